//! polecam on the robot's head camera: a vehicle inside the gate ROI becomes `{"merge": true}`
//! datagrams for the moderator, at the configured rate, over real UDP.

mod common;

use std::net::UdpSocket;
use std::time::{Duration, Instant};

#[test]
fn vehicles_in_the_gate_send_merge_datagrams() {
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
    let port = sock.local_addr().unwrap().port();
    // The left video's near lane, where approaching cars pass, is the gate.
    let cfg = format!(
        "{}\n[merge]\ncamera = \"left\"\ngate = {{ x = 128, y = 96, width = 512, height = 256 }}\nurl = \"udp://127.0.0.1:{port}\"\nrate_hz = 10.0\n",
        common::demo_config_text()
    );
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("robot-head.toml");
    std::fs::write(&path, cfg).unwrap();
    let mut child =
        common::polecam().args(["run", "--camera", "left", "--frames", "72", "--config"]).arg(&path).spawn().unwrap();
    let mut got = Vec::new();
    let mut buf = [0u8; 2048];
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        match sock.recv(&mut buf) {
            Ok(n) => got.push((Instant::now(), serde_json::from_slice::<serde_json::Value>(&buf[..n]).unwrap())),
            Err(_) => {
                if let Some(st) = child.try_wait().unwrap() {
                    assert!(st.success());
                    break;
                }
                assert!(Instant::now() < deadline);
            }
        }
    }
    assert!(got.len() >= 10, "only {} merge datagrams in 3 s of a busy street", got.len());
    assert!(got.iter().all(|(_, v)| v["merge"] == true && v["camera"] == "left" && v["track_id"].as_u64().is_some()));
    let span = got.last().unwrap().0.duration_since(got[0].0).as_secs_f64();
    let rate = (got.len() - 1) as f64 / span;
    assert!(rate <= 11.0, "merge datagrams faster than rate_hz: {rate:.1}/s");
}
