//! A GeoBroadcast DENM built independently of our code — the DENM encoded by asn1tools from the
//! official ASN.1, the GN headers written byte by byte from EN 302 636-4-1 with a MAC-style GN
//! address as real stacks (Vanetza) use — reaches the live moderator over UDP. The robot inside
//! the destination area repeats it as a GeoBroadcast to the same area, payload byte for byte;
//! one for an area far away is not repeated.

use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant, SystemTime};

use v2x::framing::{unframe, AreaShape, Framing, MessageKind};

fn free_udp() -> u16 {
    UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn asn1_dir() -> PathBuf {
    std::env::var_os("POLECAM_ASSETS")
        .map_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared"), PathBuf::from)
        .join("asn1")
}

/// DENM v1 (EN 302 637-3 V1.3.1) of event `seq` by asn1tools, referenced now.
fn denm_by_asn1tools(seq: u32) -> Vec<u8> {
    let now_its = v2x::TimestampIts::from_system_time(SystemTime::now()).0;
    let value = serde_json::json!({
        "header": {"protocolVersion": 1, "messageID": 1, "stationID": 3003},
        "denm": {
            "management": {
                "actionID": {"originatingStationID": 3003, "sequenceNumber": seq},
                "detectionTime": now_its, "referenceTime": now_its,
                "eventPosition": {"latitude": 522_681_000, "longitude": 105_190_000,
                    "positionConfidenceEllipse": {"semiMajorConfidence": 100, "semiMinorConfidence": 100, "semiMajorOrientation": 0},
                    "altitude": {"altitudeValue": 800_001, "altitudeConfidence": "unavailable"}},
                "validityDuration": 600, "transmissionInterval": 500, "stationType": 15
            },
            "situation": {"informationQuality": 3, "eventType": {"causeCode": 3, "subCauseCode": 0}}
        }
    });
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/asn1/crosscheck.py");
    let mut child = Command::new("python3")
        .arg(script)
        .arg("--asn1")
        .arg(asn1_dir())
        .args(["--encode", "DENM1"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python3 with asn1tools (scripts/setup.sh)");
    use std::io::Write;
    child.stdin.take().unwrap().write_all(value.to_string().as_bytes()).unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "asn1tools: {}", String::from_utf8_lossy(&out.stderr));
    let hex = String::from_utf8(out.stdout).unwrap();
    (0..hex.trim().len()).step_by(2).map(|i| u8::from_str_radix(&hex.trim()[i..i + 2], 16).unwrap()).collect()
}

/// GN basic + common + GBC extended header (circle of `radius_m` around lat/lon) + BTP-B.
fn gbc(payload: &[u8], lat: f64, lon: f64, radius_m: u16) -> Vec<u8> {
    let e7 = |d: f64| ((d * 1e7).round() as i32).to_be_bytes();
    let mut p = vec![0x11, 0x00, 0x50, 10]; // basic: v1, NH common, LT 1 s, RHL 10
    p.extend_from_slice(&[0x20, 0x40, 0x00, 0x00]); // common: NH BTP-B, GBC circle, TC 0, flags
    p.extend_from_slice(&((4 + payload.len()) as u16).to_be_bytes());
    p.extend_from_slice(&[10, 0x00]); // MHL 10: not forwarded yet
    p.extend_from_slice(&[0x00, 0x01, 0x00, 0x00]); // SN, reserved
    p.extend_from_slice(&[0x3c, 0x00, 0x02, 0x11, 0x22, 0x33, 0x44, 0x55]); // ST RSU, MID = a MAC address
    p.extend_from_slice(&1u32.to_be_bytes());
    p.extend_from_slice(&e7(52.2681));
    p.extend_from_slice(&e7(10.5190));
    p.extend_from_slice(&[0, 0, 0, 0]);
    p.extend_from_slice(&e7(lat));
    p.extend_from_slice(&e7(lon));
    p.extend_from_slice(&radius_m.to_be_bytes());
    p.extend_from_slice(&[0, 0, 0, 0, 0, 0]);
    p.extend_from_slice(&[0x07, 0xd2, 0x00, 0x00]); // BTP-B port 2002
    p.extend_from_slice(payload);
    p
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_independent_gbc_denm_is_repeated_to_its_area() {
    let obu_in = free_udp();
    let air = UdpSocket::bind("127.0.0.1:0").unwrap();
    air.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let cfg_path = dir.path().join("robot.toml");
    std::fs::write(
        &cfg_path,
        format!(
            "station_id = 4242\n[obu]\nlisten = \"udp://127.0.0.1:{obu_in}\"\nsend = \"udp://{}\"\nframing = \"gn\"\n\
             [map]\nrobot = [52.2670, 10.5210]\nroad = [[52.26707, 10.51880], [52.26707, 10.52390]]\n[cam]\nenabled = false\n",
            air.local_addr().unwrap()
        ),
    )
    .unwrap();
    let cfg = moderator::config::RobotConfig::load(&cfg_path).unwrap();
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let task = tokio::spawn(moderator::runner::run(cfg, stop_rx));
    tokio::time::sleep(Duration::from_millis(300)).await;

    let here = denm_by_asn1tools(7);
    let far = denm_by_asn1tools(8);
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    // Event 7 for a 500 m circle around the robot; event 8 for a circle 5 km away.
    tx.send_to(&gbc(&here, 52.2670, 10.5210, 500), ("127.0.0.1", obu_in)).unwrap();
    tx.send_to(&gbc(&far, 52.3120, 10.5210, 500), ("127.0.0.1", obu_in)).unwrap();

    let mut repeats = Vec::new();
    let mut buf = [0u8; 2048];
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(1500) {
        if let Ok(n) = air.recv(&mut buf) {
            repeats.push(buf[..n].to_vec());
        }
    }
    let _ = stop_tx.send(true);
    task.await.unwrap().unwrap();

    assert!(!repeats.is_empty(), "the DENM inside the area was not repeated");
    for r in &repeats {
        let u = unframe(r).unwrap();
        assert_eq!((u.framing, u.kind), (Framing::Gn, Some(MessageKind::Denm)));
        assert_eq!(u.message, &here[..], "forwarded byte for byte; the far event never repeated");
        let gn = u.gn.unwrap();
        let area = gn.destination_area.expect("repeated as a GeoBroadcast");
        assert_eq!((area.shape, area.a_m), (AreaShape::Circle, 500.0));
        assert!((area.lat_deg - 52.2670).abs() < 1e-7 && (area.lon_deg - 10.5210).abs() < 1e-7);
        assert_eq!(gn.hops(), 0);
        assert_eq!(r[6] & 0x3f, 0, "DENM traffic class DP0");
    }
    // transmissionInterval 500 ms over 1.2 s: two or three repetitions, not a flood.
    assert!((2..=4).contains(&repeats.len()), "{} repetitions", repeats.len());
}
