//! Health and metrics over HTTP while the demo runs, with the OBU refusing datagrams (a closed
//! UDP port): sends fail and are counted, health says degraded and why, the pipeline goes on,
//! and CPMs arrive again as soon as the OBU is back.

mod common;

use std::time::{Duration, Instant};

fn get(url: &str) -> (u16, String) {
    match ureq::get(url).call() {
        Ok(r) => (r.status(), r.into_string().unwrap()),
        Err(ureq::Error::Status(code, r)) => (code, r.into_string().unwrap()),
        Err(e) => panic!("GET {url}: {e}"),
    }
}

#[test]
fn metrics_count_refused_sends_and_health_degrades() {
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let closed_udp = std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port(); // closed on drop
                                                                                                     // A site config as a Jetson's would read: TensorRT first. On this CPU wheel it falls back,
                                                                                                     // and health must say so (the demo itself asks for the CPU and is healthy).
    let demo = common::demo_config_text();
    assert!(demo.contains("execution_providers = [\"cpu\"]"), "the demo asks for the CPU it runs on");
    let cfg = format!(
        "{}\n[telemetry]\nlisten = \"127.0.0.1:{port}\"\n",
        demo.replace("execution_providers = [\"cpu\"]", "execution_providers = [\"tensorrt\", \"cuda\", \"cpu\"]")
    );
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("site.toml");
    std::fs::write(&path, cfg).unwrap();
    let mut child = common::polecam()
        .args(["run", "--frames", "150", "--obu", &format!("udp://127.0.0.1:{closed_udp}"), "--config"])
        .arg(&path)
        .spawn()
        .unwrap();
    let base = format!("http://127.0.0.1:{port}");
    let deadline = Instant::now() + Duration::from_secs(30);
    let (mut metrics, mut health) = (String::new(), (0, String::new()));
    while Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(300));
        let Ok(response) = ureq::get(&format!("{base}/metrics")).call() else { continue };
        // prometheus-client writes OpenMetrics text (it ends in `# EOF`): say so to the scraper.
        assert_eq!(response.header("Content-Type"), Some(polecam::telemetry::health::METRICS_CONTENT_TYPE));
        metrics = get(&format!("{base}/metrics")).1;
        health = get(&format!("{base}/health"));
        let errors = metrics
            .lines()
            .find(|l| l.starts_with("polecam_udp_send_errors_total"))
            .and_then(|l| l.split_whitespace().last()?.parse::<u64>().ok())
            .unwrap_or(0);
        if errors >= 2 {
            break;
        }
    }
    // The OBU comes back (its port opens): CPMs arrive again, without a restart.
    let obu = std::net::UdpSocket::bind(("127.0.0.1", closed_udp)).expect("rebinding the OBU port");
    obu.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
    let mut buf = [0u8; 4096];
    let n = obu.recv(&mut buf).expect("no CPM after the OBU came back");
    assert!(v2x::message::decode_datagram(&buf[..n]).is_ok());
    assert!(child.wait().unwrap().success(), "the pipeline must survive a refusing OBU");
    for needle in [
        "polecam_frames_read_total{camera=\"left\"}",
        "polecam_frames_processed_total{camera=\"right\"}",
        "polecam_stage_latency_ms_bucket",
        "polecam_execution_provider{camera=\"left\",provider=\"cpu\"} 1",
        "polecam_cpm_object_age_ms_count",
        "polecam_frames_dropped_total",
    ] {
        assert!(metrics.contains(needle), "metrics lack {needle}:\n{metrics}");
    }
    let errors: u64 = metrics
        .lines()
        .find(|l| l.starts_with("polecam_udp_send_errors_total"))
        .and_then(|l| l.split_whitespace().last()?.parse().ok())
        .unwrap();
    assert!(errors >= 2, "refused sends were not counted:\n{metrics}");
    assert_eq!(health.0, 503, "{}", health.1);
    let h: serde_json::Value = serde_json::from_str(&health.1).unwrap();
    assert_eq!(h["status"], "degraded");
    assert!(h["reasons"].as_array().unwrap().iter().any(|r| r.as_str().unwrap().contains("OBU")), "{h}");
    // The preferred TensorRT provider is not in the CPU wheel: the fallback is in health.
    assert!(
        h["reasons"]
            .as_array()
            .unwrap()
            .iter()
            .any(|r| r.as_str().unwrap().contains("fell back to execution provider cpu (tensorrt: not built")),
        "{h}"
    );
}
