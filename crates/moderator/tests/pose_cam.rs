//! Live loop over UDP: the robot's own CAMs follow its pose feed (decoded from the bytes it
//! sends), carry the low-frequency container with the path it came along, and fall back to the
//! standby point — with health saying so — when the pose goes stale.

use std::net::UdpSocket;
use std::time::{Duration, Instant};

use v2x::geo::LocalFrame;
use v2x::message::{decode_datagram, V2xMessage};

fn free_udp() -> u16 {
    UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// The robot's CAMs received on `rx` for `d`.
fn cams(rx: &UdpSocket, d: Duration) -> Vec<v2x::cam::Cam> {
    let mut out = Vec::new();
    let mut buf = [0u8; 2048];
    let t0 = Instant::now();
    while t0.elapsed() < d {
        if let Ok(n) = rx.recv(&mut buf) {
            if let Ok(m) = decode_datagram(&buf[..n]) {
                if let V2xMessage::Cam { cam } = m.message {
                    out.push(cam);
                }
            }
        }
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cams_follow_the_pose_feed_and_fall_back_to_standby() {
    let (obu_in, pose, http) =
        (free_udp(), free_udp(), std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port());
    let air = UdpSocket::bind("127.0.0.1:0").unwrap();
    air.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let cfg_path = dir.path().join("robot.toml");
    std::fs::write(
        &cfg_path,
        format!(
            "station_id = 4242\n[obu]\nlisten = \"udp://127.0.0.1:{obu_in}\"\nsend = \"udp://{}\"\nframing = \"gn\"\n\
             [map]\nrobot = [52.2670, 10.5210]\nroad = [[52.26707, 10.51880], [52.26707, 10.52390]]\n\
             [pose]\nlisten = \"udp://127.0.0.1:{pose}\"\nstale_after_s = 0.5\n[telemetry]\nlisten = \"127.0.0.1:{http}\"\n",
            air.local_addr().unwrap()
        ),
    )
    .unwrap();
    let cfg = moderator::config::RobotConfig::load(&cfg_path).unwrap();
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let task = tokio::spawn(moderator::runner::run(cfg, stop_rx));
    let frame = LocalFrame::new(52.2670, 10.5210);
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();

    // No pose yet: the standby point, and health says why.
    // The first CAM goes out on the first cycle; 2 s leave room for a slow start on a loaded CI
    // machine (once, 1.2 s saw none), and a moderator that failed to start says why.
    let first = tokio::task::block_in_place(|| cams(&air, Duration::from_millis(2000)));
    if first.is_empty() && task.is_finished() {
        panic!("the moderator stopped before its first CAM: {:?}", task.await);
    }
    assert!(!first.is_empty(), "no CAM within 2 s of the start");
    assert!((first[0].position.lat_deg - 52.2670).abs() < 1e-6 && (first[0].position.lon_deg - 10.5210).abs() < 1e-6);
    assert!(first[0].path_history.is_some(), "the first CAM carries the low-frequency container");
    // Nothing measured a heading or a speed at the standby point: unavailable, not the road's
    // heading at 1° nor a speed confidence nobody stated; a vehicle station, since a CAM has
    // no pedestrian container (EN 302 637-2 §4).
    assert_eq!(
        (first[0].heading_deg, first[0].heading_confidence_deg, first[0].speed_mps, first[0].speed_confidence_mps),
        (None, None, None, None)
    );
    assert_eq!(first[0].station_type, v2x::cam::station_type::SPECIAL_VEHICLES);
    let health = ureq::get(&format!("http://127.0.0.1:{http}/health"))
        .call()
        .map(|r| r.into_string().unwrap())
        .unwrap_or_else(|e| match e {
            ureq::Error::Status(_, r) => r.into_string().unwrap(),
            e => panic!("{e}"),
        });
    assert!(health.contains("robot pose"), "{health}");

    // The robot walks east at 2 m/s, 10 poses a second, for 2.5 s.
    let walk = tokio::task::spawn_blocking(move || {
        for i in 0..25 {
            let msg = format!(
                r#"{{"east_m": {}, "north_m": 1.0, "speed_mps": 2.0, "heading_deg": 90.0, "speed_confidence_mps": 0.3}}"#,
                i as f64 * 0.2
            );
            tx.send_to(msg.as_bytes(), ("127.0.0.1", pose)).unwrap();
            std::thread::sleep(Duration::from_millis(100));
        }
    });
    let moving = tokio::task::block_in_place(|| cams(&air, Duration::from_millis(2400)));
    walk.await.unwrap();
    let last = moving.last().expect("CAMs while walking");
    let (e, n) = frame.to_local(last.position.lat_deg, last.position.lon_deg);
    assert!(e > 2.0 && (n - 1.0).abs() < 0.1, "CAM at ({e:.2}, {n:.2}) m: not following the pose");
    assert_eq!((last.speed_mps, last.heading_deg), (Some(2.0), Some(90.0)));
    assert_eq!(
        (last.speed_confidence_mps, last.heading_confidence_deg),
        (Some(0.3), None),
        "the feed's own confidences, and only those"
    );
    // Moving at 2 m/s: 0.5 m/s speed steps and 4 m position steps trigger CAMs faster than 1 Hz.
    assert!(moving.len() >= 3, "{} CAMs in 2.4 s", moving.len());
    let path = moving
        .iter()
        .rev()
        .find_map(|c| c.path_history.clone().filter(|p| !p.is_empty()))
        .expect("a path history while walking");
    let (pe, _) = frame.to_local(path[0].lat_deg, path[0].lon_deg);
    assert!(pe < e, "the newest path point lies behind the current position");

    // The feed stops: after 0.5 s the CAMs are back at the standby point.
    let stale = tokio::task::block_in_place(|| cams(&air, Duration::from_millis(2000)));
    let last = stale.last().expect("CAMs after the feed stopped");
    assert!(
        (last.position.lat_deg - 52.2670).abs() < 1e-6 && (last.position.lon_deg - 10.5210).abs() < 1e-6,
        "{last:?}"
    );
    let _ = stop_tx.send(true);
    task.await.unwrap().unwrap();
}
