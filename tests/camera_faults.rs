//! A camera that cannot see does not read as an empty road (issue 43). The demo's left camera
//! plays 12 s of its real footage in which ffmpeg (independently of the product) froze the
//! stream on one frame for 2 s (4–6 s) and blacked it out for 2 s (8–10 s). Through the real
//! pipeline at real time, the pole's CPMs — decoded from the OBU socket — stop stating that
//! camera's sensor, and carry none of its objects, while each fault stands, and state it again
//! once the camera sees; the log names each fault and its end.

mod common;

use std::net::UdpSocket;
use std::process::Command;
use std::time::{Duration, Instant};

use v2x::message::{decode_datagram, V2xMessage};

#[test]
fn a_frozen_then_blacked_out_camera_withdraws_its_region_and_gets_it_back() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let video = d.join("faults.mkv");
    // 24 fps: frames 96..143 repeat frame 96 exactly, frames 192..239 are black. FFV1 is
    // lossless, so a repeated frame decodes to the same pixels, as a frozen USB stream gives.
    let st = Command::new("ffmpeg")
        .args(["-loglevel", "error", "-y", "-i"])
        .arg(common::assets().join("data/videos/roadside-along-road-1.mp4"))
        .args([
            "-filter_complex",
            "[0:v]split[a][b];[a][b]freezeframes=first=96:last=143:replace=96,\
             drawbox=x=0:y=0:w=iw:h=ih:color=black:t=fill:enable='between(n,192,239)'",
            "-frames:v",
            "288",
            "-c:v",
            "ffv1",
        ])
        .arg(&video)
        .status()
        .expect("ffmpeg must be installed (apt-get install ffmpeg)");
    assert!(st.success());
    let config = d.join("faults.toml");
    let text = common::demo_config_text().replacen(
        "${assets}/data/videos/roadside-along-road-1.mp4",
        video.to_str().unwrap(),
        1,
    );
    std::fs::write(&config, text).unwrap();
    let obu = UdpSocket::bind("127.0.0.1:0").unwrap();
    obu.set_read_timeout(Some(Duration::from_millis(500))).unwrap();
    let mut child = common::polecam()
        .args([
            "run",
            "--camera",
            "left",
            "--obu",
            &format!("udp://{}", obu.local_addr().unwrap()),
            "--framing",
            "uper",
        ])
        .arg("--config")
        .arg(&config)
        .env("RUST_LOG", "info")
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(d.join("stderr.txt")).unwrap())
        .spawn()
        .unwrap();
    // (arrival, sensor 1 stated, objects of sensor 1)
    let mut cpms: Vec<(Instant, bool, usize)> = Vec::new();
    let mut buf = [0u8; 4096];
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(120) {
        match obu.recv(&mut buf) {
            Ok(n) => {
                let m = decode_datagram(&buf[..n]).unwrap_or_else(|e| panic!("CPM does not decode: {e}"));
                let V2xMessage::Cpm { cpm, .. } = m.message else { panic!("not a CPM") };
                let stated = cpm.sensors.iter().any(|s| s.sensor_id == 1);
                let objects = cpm.objects.iter().filter(|o| o.sensor_ids.contains(&1)).count();
                cpms.push((Instant::now(), stated, objects));
            }
            Err(_) if child.try_wait().unwrap().is_some() => break,
            Err(_) => {}
        }
    }
    let status = child.wait().unwrap();
    let log = std::fs::read_to_string(d.join("stderr.txt")).unwrap();
    assert!(status.success(), "{log}");
    for said in ["camera 'left': frozen at frame", "camera 'left': dark or covered at frame", "sees again"] {
        assert!(log.contains(said), "the log does not say {said:?}:\n{log}");
    }
    // No CPM states a sensor that carries none of its objects, or objects of a sensor it does
    // not state.
    assert!(cpms.iter().all(|&(_, stated, objects)| stated || objects == 0), "objects of an unstated sensor");
    // The runs of CPMs without the sensor, after it was first stated: the two faults (the
    // source's end may add one at the very end, which is not a fault window).
    let first = cpms.iter().position(|c| c.1).expect("the sensor is never stated");
    let mut gaps: Vec<(Instant, Instant)> = Vec::new();
    let mut open: Option<Instant> = None;
    for &(t, stated, _) in &cpms[first..] {
        match (stated, open) {
            (false, None) => open = Some(t),
            (true, Some(a)) => {
                gaps.push((a, t));
                open = None;
            }
            _ => {}
        }
    }
    let spans: Vec<f64> = gaps.iter().map(|(a, b)| b.duration_since(*a).as_secs_f64()).collect();
    assert_eq!(gaps.len(), 2, "withdrawn spans (s): {spans:?}\n{log}");
    // A 2 s fault, raised within 0.5 s and cleared within 0.5 s of the stream coming back
    // (0.3 s each here), seen at the CPMs' 0.2 s period and the pipeline's latency.
    for s in &spans {
        assert!((1.2..=2.9).contains(s), "withdrawn spans (s): {spans:?}");
    }
    let stated_share = cpms[first..].iter().filter(|c| c.1).count() as f64 / cpms[first..].len() as f64;
    eprintln!(
        "{} CPMs, sensor stated in {stated_share:.2} of them after its first frame; withdrawn spans {spans:?} s",
        cpms.len()
    );
}
