//! TS 103 097 end to end between our binaries, checked by an independent verifier:
//! `polecam pki init` writes a site PKI; `polecam run` with `sign+verify` signs its CPMs;
//! `polecam listen --trust` verifies them and names why it refuses a tampered byte, an unsigned
//! message and a foreign PKI's signature; the moderator (`sign+verify`) takes the pole's signed
//! CPMs and a signed DENM, refuses and counts the bad ones on /metrics, and signs its CAMs and
//! the DENM it repeats. `tests/security/verify_1609.py` (its own COER walker + the Python
//! `cryptography` package) verifies every signature in both pcaps.

mod common;

use std::io::{BufRead, BufReader};
use std::net::UdpSocket;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, SystemTime};

use v2x::framing::{frame_into, Framing, GnSource, MessageKind};
use v2x::{GeoPosition, TimestampIts};

fn pki(dir: &Path) {
    let st = common::polecam().args(["pki", "init", "--days", "30", "--out"]).arg(dir).status().unwrap();
    assert!(st.success());
    let trust = dir.join("trust");
    std::fs::create_dir_all(&trust).unwrap();
    for f in ["root.cert", "aa.cert"] {
        std::fs::copy(dir.join(f), trust.join(f)).unwrap();
    }
}

fn independent_check(pki: &Path, pcap: &Path) -> serde_json::Value {
    let out = Command::new("python3")
        .arg(common::repo().join("tests/security/verify_1609.py"))
        .arg(pki)
        .arg(pcap)
        .output()
        .expect("python3 runs");
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(out.status.success(), "independent verification failed: {text}\n{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_str(&text).unwrap()
}

/// Sends `datagrams` to a fresh `polecam listen --trust` and returns its JSON lines.
fn listen_verified(trust: &Path, datagrams: &[Vec<u8>]) -> Vec<serde_json::Value> {
    let port = UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let mut child = common::polecam()
        .args([
            "listen",
            "--bind",
            &format!("udp://127.0.0.1:{port}"),
            "--count",
            &datagrams.len().to_string(),
            "--trust",
        ])
        .arg(trust)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Wait until it listens.
    let mut err = BufReader::new(child.stderr.take().unwrap());
    let mut line = String::new();
    while !line.contains("listening on") {
        line.clear();
        assert!(err.read_line(&mut line).unwrap() > 0, "listen exited early");
    }
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    for d in datagrams {
        tx.send_to(d, ("127.0.0.1", port)).unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success());
    String::from_utf8_lossy(&out.stdout).lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

#[test]
fn signed_messages_round_trip_and_tampering_is_refused_with_its_reason() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    pki(d);
    let trust = d.join("trust");

    // The pole signs its CPMs.
    let cfg = d.join("pole.toml");
    let text = common::demo_config_text().replace("framing = \"btp-b\"", "framing = \"gn\"")
        + &format!(
            "\n[security]\nmode = \"sign+verify\"\ncertificate = \"{}\"\nkey = \"{}\"\ntrust_dir = \"{}\"\n",
            d.join("pole.cert").display(),
            d.join("pole.key").display(),
            trust.display()
        );
    std::fs::write(&cfg, text).unwrap();
    let pole_pcap = d.join("pole.pcap");
    let args: Vec<&std::ffi::OsStr> = vec![
        "run".as_ref(),
        "--frames".as_ref(),
        "60".as_ref(),
        "--pcap".as_ref(),
        pole_pcap.as_os_str(),
        "--config".as_ref(),
        cfg.as_os_str(),
    ];
    let cpms: Vec<Vec<u8>> =
        common::run_and_receive(&args, Duration::from_secs(60)).into_iter().map(|(_, b)| b).collect();
    assert!(cpms.len() >= 5, "{} CPMs", cpms.len());
    assert!(cpms.iter().all(|b| b[0] == 0x12), "every GN packet has next header = secured packet");

    // polecam listen --trust: all verify; a flipped byte, an unsigned CPM and a foreign PKI's
    // signature are refused, each with its reason.
    let mut tampered = cpms[1].clone();
    tampered[40] ^= 0x01; // inside the signed GN extended header (source position vector)
    let other = tempfile::tempdir().unwrap();
    pki(other.path());
    let mut foreign =
        v2x::security::SigningIdentity::load(&other.path().join("pole.cert"), &other.path().join("pole.key")).unwrap();
    let src = GnSource::new(9, 15, GeoPosition::new(52.2670, 10.5210));
    let cpm = v2x::cpm::encode_cpm(&v2x::cpm::sample_cpm(2), v2x::cpm::CpmEncoding::Conformant).unwrap();
    let mut unsigned = Vec::new();
    frame_into(
        &mut unsigned,
        Framing::Gn,
        MessageKind::Cpm,
        &cpm,
        &src,
        TimestampIts::from_system_time(SystemTime::now()),
    )
    .unwrap();
    let mut foreign_signed = unsigned[..4].to_vec();
    foreign_signed[0] = 0x12;
    foreign.sign_into(
        &mut foreign_signed,
        &unsigned[4..],
        v2x::security::PSID_CPM,
        TimestampIts::from_system_time(SystemTime::now()),
        None,
    );
    let mut all = cpms.clone();
    all.extend([tampered.clone(), unsigned.clone(), foreign_signed]);
    let lines = listen_verified(&trust, &all);
    assert_eq!(lines.len(), all.len());
    for l in &lines[..cpms.len()] {
        assert_eq!(l["security"], "verified", "{l}");
        assert_eq!(l["message"]["type"], "CPM");
    }
    let reasons: Vec<&serde_json::Value> = lines[cpms.len()..].iter().map(|l| &l["security"]["rejected"]).collect();
    assert_eq!(reasons, ["bad_signature", "unsigned", "chain_invalid"], "{:?}", &lines[cpms.len()..]);

    // The independent verifier agrees on every CPM the pole sent.
    let report = independent_check(d, &pole_pcap);
    assert_eq!(report["verified"], report["packets"], "{report}");
    assert_eq!(report["by_psid"]["639"], report["packets"]);
    assert!(
        report["full_certificate"].as_u64().unwrap() >= 1,
        "the certificate goes out in full at least once a second"
    );

    // The robot, sign+verify: takes the pole's CPMs and a pole-signed DENM, refuses the bad
    // ones, signs its CAMs and the DENM it repeats.
    let rt = tokio::runtime::Runtime::new().unwrap();
    let obu_in = UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let http = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let air = UdpSocket::bind("127.0.0.1:0").unwrap();
    let robot_pcap = d.join("robot.pcap");
    let robot_cfg = d.join("robot.toml");
    std::fs::write(
        &robot_cfg,
        format!(
            "station_id = 4242\n[obu]\nlisten = \"udp://127.0.0.1:{obu_in}\"\nsend = \"udp://{}\"\nframing = \"gn\"\npcap = \"{}\"\n\
             [map]\nrobot = [52.2670, 10.5210]\nroad = [[52.26707, 10.51880], [52.26707, 10.52390]]\n[telemetry]\nlisten = \"127.0.0.1:{http}\"\n\
             [security]\nmode = \"sign+verify\"\ncertificate = \"{}\"\nkey = \"{}\"\ntrust_dir = \"{}\"\n",
            air.local_addr().unwrap(),
            robot_pcap.display(),
            d.join("robot.cert").display(),
            d.join("robot.key").display(),
            trust.display()
        ),
    )
    .unwrap();
    let cfg = moderator::config::RobotConfig::load(&robot_cfg).unwrap();
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let task = rt.spawn(moderator::runner::run(cfg, stop_rx));
    std::thread::sleep(Duration::from_millis(300));
    let mut pole = v2x::security::SigningIdentity::load(&d.join("pole.cert"), &d.join("pole.key")).unwrap();
    let now = TimestampIts::from_system_time(SystemTime::now());
    let mut denm = v2x::denm::sample_denm(v2x::denm::DenmVersion::V2);
    (denm.detection_time, denm.reference_time, denm.action_id.originating_station_id, denm.station_id) =
        (now, now, 77, 77);
    let mut gn = Vec::new();
    frame_into(&mut gn, Framing::Gn, MessageKind::Denm, &v2x::denm::encode_denm(&denm).unwrap(), &src, now).unwrap();
    let mut signed_denm = gn[..4].to_vec();
    signed_denm[0] = 0x12;
    pole.sign_into(&mut signed_denm, &gn[4..], v2x::security::PSID_DENM, now, Some((52.2670, 10.5210)));
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    for b in cpms.iter().chain([&signed_denm, &tampered, &unsigned]) {
        tx.send_to(b, ("127.0.0.1", obu_in)).unwrap();
    }
    std::thread::sleep(Duration::from_millis(1800));
    let metrics = ureq::get(&format!("http://127.0.0.1:{http}/metrics")).call().unwrap().into_string().unwrap();
    let _ = stop_tx.send(true);
    let stats = rt.block_on(task).unwrap().unwrap();
    let metric = |name: &str| -> f64 {
        metrics
            .lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.rsplit(' ').next())
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("{name} not in /metrics:\n{metrics}"))
    };
    assert_eq!(metric("moderator_security_rejected_total{reason=\"bad_signature\"}"), 1.0);
    assert_eq!(metric("moderator_security_rejected_total{reason=\"unsigned\"}"), 1.0);
    assert_eq!(metric("moderator_security_verified_total"), (cpms.len() + 1) as f64);
    assert_eq!(
        stats.cpms.load(std::sync::atomic::Ordering::Relaxed) as usize,
        cpms.len(),
        "only verified CPMs reach fusion"
    );
    assert!(stats.denms_repeated.load(std::sync::atomic::Ordering::Relaxed) >= 1, "the verified DENM is repeated");
    let report = independent_check(d, &robot_pcap);
    assert!(report["by_psid"]["36"].as_u64().unwrap() >= 1, "signed CAMs: {report}");
    assert!(
        report["by_psid"]["37"].as_u64().unwrap() >= 2,
        "the pole's DENM as received and the robot's repeat: {report}"
    );
}
