//! The demo's CPMs as the standards say, checked by an independent decoder: `polecam run` on
//! the shipped demo writes a pcap, and tests/conformance/demo_pcap.py walks its Ethernet, GN and
//! BTP headers by hand and decodes every CPM with asn1tools over the official ETSI modules,
//! asserting each rule with its clause (GN address = link address, PAI from the survey, one
//! CPM per reference time, objectAge ≤ 1500, every object inside its sensor's sector and on
//! the lanes that sensor was calibrated on).

mod common;

#[test]
fn the_demo_pcap_follows_every_rule() {
    let dir = tempfile::tempdir().unwrap();
    let pcap = dir.path().join("demo.pcap");
    // An OBU that listens, so that every CPM is sent (and recorded) once. In real time, as
    // the demo runs: played as fast as possible the 5 Hz schedule meets frames at the CPU's
    // pace and sent 5 to 135 objects in 150 frames from run to run (real time: 141-157 in 120).
    let obu = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let out = common::polecam()
        .args(["run", "--frames", "120", "--obu", &format!("udp://{}", obu.local_addr().unwrap()), "--pcap"])
        .arg(&pcap)
        .arg("--config")
        .arg(common::repo().join("configs/demo.toml"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let check = std::process::Command::new("python3")
        .arg(common::repo().join("tests/conformance/demo_pcap.py"))
        .arg("--asn1")
        .arg(common::assets().join("asn1"))
        .arg("--pcap")
        .arg(&pcap)
        // configs/demo.toml surveys the pole to 0.5 m: below itsGnPaiInterval / 2.
        .args(["--pai", "1"])
        // Its sensors 1 and 2 are the cameras calibrated from these points (lanes and all).
        .arg(format!("--lanes=1={}", common::repo().join("calibration/left-points.csv").display()))
        .arg(format!("--lanes=2={}", common::repo().join("calibration/right-points.csv").display()))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&check.stdout).to_string() + &String::from_utf8_lossy(&check.stderr);
    assert!(check.status.success(), "{text}");
    let objects: u32 =
        text.lines().last().and_then(|l| l.split(", ").nth(1)?.split(' ').next()?.parse().ok()).unwrap_or(0);
    assert!(objects > 20, "too few objects to judge the rules: {text}");
}
