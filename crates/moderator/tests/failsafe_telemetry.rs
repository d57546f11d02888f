//! Live loop over UDP: CPMs stop while a local road user signals a merge → STOP (fail-safe)
//! within 500 ms of the staleness limit; health degrades and metrics say DANGER.

use std::net::UdpSocket;
use std::time::{Duration, Instant};

use v2x::cpm::{self, Cpm, CpmEncoding};
use v2x::framing::{frame_into, Framing, GnSource, MessageKind};
use v2x::{GeoPosition, TimestampIts};

fn free_udp() -> u16 {
    UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn metric(text: &str, name: &str) -> Option<f64> {
    text.lines().find(|l| l.starts_with(name)).and_then(|l| l.split_whitespace().last()?.parse().ok())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stale_cpms_during_a_merge_stop_the_traffic() {
    let (obu_in, obu_out, merge) = (free_udp(), free_udp(), free_udp());
    let http = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let dir = tempfile::tempdir().unwrap();
    let cfg_path = dir.path().join("robot.toml");
    std::fs::write(
        &cfg_path,
        format!(
            "station_id = 4242\n[obu]\nlisten = \"udp://127.0.0.1:{obu_in}\"\nsend = \"udp://127.0.0.1:{obu_out}\"\n\
             [map]\nrobot = [52.2670, 10.5210]\nroad = [[52.26707, 10.51880], [52.26707, 10.52390]]\n\
             [decision]\nstale_after_s = 1.0\nhold_down_s = 0.2\n[merge]\nlisten = \"udp://127.0.0.1:{merge}\"\nhold_s = 0.5\n\
             [telemetry]\nlisten = \"127.0.0.1:{http}\"\n"
        ),
    )
    .unwrap();
    let cfg = moderator::config::RobotConfig::load(&cfg_path).unwrap();
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let task = tokio::spawn(moderator::runner::run(cfg, stop_rx));
    tokio::time::sleep(Duration::from_millis(300)).await;

    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let src = GnSource::new(1001, 15, GeoPosition::new(52.2671, 10.5210));
    let empty_cpm = || {
        let c = Cpm {
            station_id: 1001,
            reference_time: TimestampIts::from_system_time(std::time::SystemTime::now()),
            reference_position: GeoPosition::new(52.2671, 10.5210),
            // Its cameras state 400 m each way along the (east–west) road: the road is known
            // empty, not merely unseen.
            sensors: moderator::projection::Projector::along_road_sensors(400.0, 0.0),
            objects: vec![],
            total_objects: 0,
            segment: None,
            originating_rsu: false,
        };
        let mut b = Vec::new();
        frame_into(
            &mut b,
            Framing::BtpB,
            MessageKind::Cpm,
            &cpm::encode_cpm(&c, CpmEncoding::Conformant).unwrap(),
            &src,
            TimestampIts(0),
        )
        .unwrap();
        b
    };
    let metrics = || ureq::get(&format!("http://127.0.0.1:{http}/metrics")).call().unwrap().into_string().unwrap();
    // The first CPM is in before the first merge request: a request with no CPM yet is a
    // fail-safe STOP (correctly), and the loop's select may take the two datagrams of one
    // round in either order.
    let t0 = Instant::now();
    while metric(&metrics(), "moderator_messages_received_total{type=\"cpm\"}").unwrap_or(0.0) < 1.0 {
        assert!(t0.elapsed() < Duration::from_secs(3), "the moderator took no CPM in 3 s");
        tx.send_to(&empty_cpm(), ("127.0.0.1", obu_in)).unwrap();
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    // 1.5 s of fresh (empty) CPMs and a merge signal: SAFE, nothing approaches.
    let t0 = Instant::now();
    let mut last_cpm = t0;
    while t0.elapsed() < Duration::from_millis(1500) {
        // Staleness counts from the CPM's reference time, stamped here: the 1 s runs from
        // the last one sent, not from the end of this loop (up to 100 ms later).
        last_cpm = Instant::now();
        tx.send_to(&empty_cpm(), ("127.0.0.1", obu_in)).unwrap();
        tx.send_to(br#"{"merge": true}"#, ("127.0.0.1", merge)).unwrap();
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert_eq!(metric(&metrics(), "moderator_state_danger"), Some(0.0), "{}", metrics());
    // CPMs stop; the merge signal goes on.
    let mut stopped_after = None;
    while last_cpm.elapsed() < Duration::from_secs(3) {
        tx.send_to(br#"{"merge": true}"#, ("127.0.0.1", merge)).unwrap();
        if metric(&metrics(), "moderator_state_danger") == Some(1.0) {
            stopped_after = Some(last_cpm.elapsed());
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let after = stopped_after.expect("no fail-safe STOP within 3 s of the last CPM");
    assert!(
        after >= Duration::from_millis(950) && after <= Duration::from_millis(1500),
        "fail-safe after {after:?} (limit 1 s + 500 ms)"
    );
    let health = match ureq::get(&format!("http://127.0.0.1:{http}/health")).call() {
        Err(ureq::Error::Status(503, r)) => r.into_string().unwrap(),
        other => panic!("health should be 503 degraded: {other:?}"),
    };
    assert!(health.contains("no CPM for") && health.contains("DANGER"), "{health}");
    let m = metrics();
    assert_eq!(metric(&m, "moderator_stops_total"), Some(1.0), "{m}");
    assert!(metric(&m, "moderator_messages_received_total{type=\"cpm\"}").unwrap() >= 10.0, "{m}");
    // A scraper learns the format from the media type (the OpenMetrics text prometheus-client
    // writes).
    let r = ureq::get(&format!("http://127.0.0.1:{http}/metrics")).call().unwrap();
    assert_eq!(r.header("Content-Type"), Some(moderator::telemetry::METRICS_CONTENT_TYPE));
    let _ = stop_tx.send(true);
    task.await.unwrap().unwrap();
}
