//! The moderator on the raw-Ethernet GN link (`eth://lo`): it takes a car's CAM from an
//! Ethernet II frame (EtherType 0x8947) written here with a packet socket of our own, and its own
//! CAMs leave as such frames. Needs CAP_NET_RAW (CI runs as root).

use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

mod common;

use v2x::ethernet::PacketSocket;
use v2x::message::{decode_datagram, V2xMessage};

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
    let (stop_tx, task) = common::start(
        dir.path(),
        "station_id = 4242\n[obu]\nlisten = \"eth://lo\"\nsend = \"eth://lo\"\nframing = \"gn\"\n\
         [map]\nrobot = [52.2670, 10.5210]\nroad = [[52.26707, 10.51880], [52.26707, 10.52390]]\n",
    );
    let mut gn = Vec::new();
    let mut buf = vec![0u8; 4096];
    let mut robot_cams = 0;
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(2500) {
        common::car_cam_gn(&mut gn);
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
