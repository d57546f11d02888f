//! The moderator on the raw-Ethernet GN link (`eth://lo`): it takes a car's CAM from an
//! Ethernet II frame (EtherType 0x8947) written here with a packet socket of our own, and its own
//! CAMs leave as such frames. Needs CAP_NET_RAW (CI runs as root).

use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use v2x::ethernet::PacketSocket;
use v2x::framing::{frame_into, Framing, GnSource, MessageKind};
use v2x::message::{decode_datagram, V2xMessage};
use v2x::{GeoPosition, TimestampIts};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cams_both_ways_over_raw_ethernet() {
    let mut peer = match PacketSocket::open("lo") {
        Err(e) if e.kind() == std::io::ErrorKind::PermissionDenied && std::env::var_os("CI").is_none() => {
            eprintln!("skipped outside CI: {e}");
            return;
        }
        r => r.unwrap(),
    };
    let dir = tempfile::tempdir().unwrap();
    let cfg_path = dir.path().join("robot.toml");
    std::fs::write(
        &cfg_path,
        "station_id = 4242\n[obu]\nlisten = \"eth://lo\"\nsend = \"eth://lo\"\nframing = \"gn\"\n\
         [map]\nrobot = [52.2670, 10.5210]\nroad = [[52.26707, 10.51880], [52.26707, 10.52390]]\n",
    )
    .unwrap();
    let cfg = moderator::config::RobotConfig::load(&cfg_path).unwrap();
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let task = tokio::spawn(moderator::runner::run(cfg, stop_rx));

    let mut car = v2x::cam::sample_cam();
    car.station_id = 77;
    let src = GnSource { station_id: 77, station_type: 5, position: GeoPosition::new(52.26707, 10.519) };
    let mut gn = Vec::new();
    let mut buf = vec![0u8; 4096];
    let mut robot_cams = 0;
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(2500) {
        frame_into(&mut gn, Framing::Gn, MessageKind::Cam, &v2x::cam::encode_cam(&car).unwrap(), &src, TimestampIts::from_system_time(std::time::SystemTime::now())).unwrap();
        peer.send(&gn).await.unwrap();
        if let Ok(Ok((_, n))) = tokio::time::timeout(Duration::from_millis(100), peer.recv(&mut buf)).await {
            if let Ok(r) = decode_datagram(&buf[..n]) {
                if let V2xMessage::Cam { cam } = r.message {
                    robot_cams += usize::from(cam.station_id == 4242);
                }
            }
        }
    }
    let _ = stop_tx.send(true);
    let stats = task.await.unwrap().unwrap();
    assert!(robot_cams >= 1, "the robot's CAMs come out as Ethernet frames");
    assert!(stats.cams.load(Ordering::Relaxed) >= 10, "the car's CAMs went in: {}", stats.cams.load(Ordering::Relaxed));
}
