//! `[obu] pcap` records what the robot sends as well as what it receives, in one file, as
//! Ethernet/GeoNetworking frames a sniffer would have captured (found missing by the Vanetza
//! interop run: the robot's own frames had to be captured from loopback).

use std::net::UdpSocket;
use std::time::Duration;

mod common;

use v2x::framing::unframe;
use v2x::message::{decode_datagram, V2xMessage};

fn free_udp() -> u16 {
    UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// (station id of the CAM, GN source MID) of every CAM record in a little-endian µs pcap.
fn cams_in_pcap(bytes: &[u8]) -> Vec<(u32, [u8; 6])> {
    assert_eq!(&bytes[..4], &0xa1b2_c3d4u32.to_le_bytes());
    let mut at = 24;
    let mut out = Vec::new();
    while at + 16 <= bytes.len() {
        let len = u32::from_le_bytes(bytes[at + 8..at + 12].try_into().unwrap()) as usize;
        let frame = &bytes[at + 16..at + 16 + len];
        assert_eq!(&frame[12..14], &[0x89, 0x47], "EtherType GeoNetworking");
        let r = decode_datagram(&frame[14..]).expect("every record is a whole GN packet");
        if let V2xMessage::Cam { cam } = r.message {
            out.push((cam.station_id, unframe(&frame[14..]).unwrap().gn.unwrap().source_address));
        }
        at += 16 + len;
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_capture_holds_both_directions() {
    let obu_in = free_udp();
    let air = UdpSocket::bind("127.0.0.1:0").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let pcap = dir.path().join("robot.pcap");
    let (stop_tx, task) = common::start(
        dir.path(),
        &format!(
            "station_id = 4242\n[obu]\nlisten = \"udp://127.0.0.1:{obu_in}\"\nsend = \"udp://{}\"\nframing = \"gn\"\npcap = \"{}\"\n\
             [map]\nrobot = [52.2670, 10.5210]\nroad = [[52.26707, 10.51880], [52.26707, 10.52390]]\n",
            air.local_addr().unwrap(),
            pcap.display()
        ),
    );
    // A car's CAM arrives from the OBU.
    let mut frame = Vec::new();
    common::car_cam_gn(&mut frame);
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    tx.send_to(&frame, ("127.0.0.1", obu_in)).unwrap();
    tokio::time::sleep(Duration::from_millis(1300)).await;
    let _ = stop_tx.send(true);
    task.await.unwrap().unwrap();

    let cams = cams_in_pcap(&std::fs::read(&pcap).unwrap());
    // The GN address ends in the sender's link-layer address (locally administered, from its station id).
    assert!(cams.iter().any(|&(id, mid)| id == 77 && mid == [0x02, 0, 0, 0, 0, 77]), "the received CAM: {cams:?}");
    assert!(cams.iter().any(|&(id, _)| id == 4242), "the robot's own CAM: {cams:?}");
}
