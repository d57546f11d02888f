//! A camera that cannot see does not read as an empty road (issue 43). The demo's left camera
//! plays 12 s of its real footage in which ffmpeg (independently of the product) froze the
//! stream on one frame for 2 s (4–6 s) and blacked it out for 2 s (8–10 s). Through the real
//! pipeline at real time, the pole's CPMs — decoded from the OBU socket — stop stating that
//! camera's sensor, and carry none of its objects, while each fault stands, and state it again
//! once the camera sees; the log names each fault and its end. A flat grey cap over the left
//! half of the lens for 3 s (11–14 s) narrows the sensor's sector instead, to the side the
//! camera still sees, and the full sector comes back after it.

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
    // 24 fps: frames 96..143 repeat frame 96 exactly, frames 192..239 are black, the left
    // half of frames 264..335 is flat grey. FFV1 is lossless, so a repeated frame decodes to
    // the same pixels, as a frozen USB stream gives.
    let st = Command::new("ffmpeg")
        .args(["-loglevel", "error", "-y", "-i"])
        .arg(common::assets().join("data/videos/roadside-along-road-1.mp4"))
        .args([
            "-filter_complex",
            "[0:v]split[a][b];[a][b]freezeframes=first=96:last=143:replace=96,\
             drawbox=x=0:y=0:w=iw:h=ih:color=black:t=fill:enable='between(n,192,239)',\
             drawbox=x=0:y=0:w=iw/2:h=ih:color=gray:t=fill:enable='between(n,264,335)'",
            "-frames:v",
            "372",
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
    // Sensor 1's opening (degrees), CPM by CPM, where stated.
    let mut openings: Vec<f64> = Vec::new();
    let mut buf = [0u8; 4096];
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(120) {
        match obu.recv(&mut buf) {
            Ok(n) => {
                let m = decode_datagram(&buf[..n]).unwrap_or_else(|e| panic!("CPM does not decode: {e}"));
                let V2xMessage::Cpm { cpm, .. } = m.message else { panic!("not a CPM") };
                let stated = cpm.sensors.iter().any(|s| s.sensor_id == 1);
                if let Some(s) = cpm.sensors.iter().find(|s| s.sensor_id == 1) {
                    openings.push((s.opening_end_deg - s.opening_start_deg).rem_euclid(360.0));
                }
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
    for said in [
        "camera 'left': frozen at frame",
        "camera 'left': dark or covered at frame",
        "camera 'left': partly covered at frame",
        "sees again",
    ] {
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
    // The half cover: a run of CPMs with a sector well under the full one, and the full one
    // after it (the half cover shows 7/16 of the width less half a column's margin).
    let full = openings.iter().cloned().fold(0.0, f64::max);
    let narrow: Vec<usize> = (0..openings.len()).filter(|&i| openings[i] < 0.75 * full).collect();
    eprintln!(
        "sensor 1's opening: full {full:.1}°, narrowed in {} CPMs to {:?}°",
        narrow.len(),
        narrow.iter().map(|&i| openings[i].round()).collect::<Vec<_>>()
    );
    assert!(narrow.len() >= 5, "the half cover never narrowed the sector: {openings:?}\n{log}");
    assert!(
        openings[narrow[narrow.len() - 1] + 1..].iter().any(|&o| o > 0.99 * full),
        "the full sector did not come back: {openings:?}"
    );
    let stated_share = cpms[first..].iter().filter(|c| c.1).count() as f64 / cpms[first..].len() as f64;
    eprintln!(
        "{} CPMs, sensor stated in {stated_share:.2} of them after its first frame; withdrawn spans {spans:?} s",
        cpms.len()
    );
}

/// Seconds since midnight UTC of a log line's RFC 3339 stamp (`…THH:MM:SS.ffffffZ`).
fn log_second_of_day(line: &str) -> Option<f64> {
    let t = line.find('T')?;
    let hms = line.get(t + 1..t + 16)?;
    let n = |a: usize, b: usize| hms.get(a..b)?.parse::<f64>().ok();
    Some((n(0, 2)? * 60.0 + n(3, 5)?) * 60.0 + n(6, 15)?)
}

fn second_of_day(t: std::time::SystemTime) -> f64 {
    t.duration_since(std::time::UNIX_EPOCH).unwrap().as_secs_f64().rem_euclid(86_400.0)
}

/// The robot's side of it: a live moderator takes the pole's CPMs while a merge is signalled
/// throughout, on an otherwise empty road (both cameras film a textured grey noise field in
/// which the detector finds nothing; ffmpeg freezes the left one for 2 s at 5 s and blacks it
/// out for 2 s at 10 s). The robot shows SAFE while both cameras see, STOP while the left one
/// cannot — the approach it covered is then not perceived, so open — and SAFE again after.
/// The site's road is slow (4 km/h: a cap of 1.7 m/s) so that the demo cameras' short
/// reporting ranges (44 m and 95 m) cover the horizon; the zone lies 20 m east of the pole, in
/// the left camera's view.
#[test]
fn the_robot_stops_while_a_camera_cannot_see_and_passes_again_after() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let noise = |size: &str, out: &std::path::Path, faults: bool| {
        let filter = if faults {
            "[0:v]split[a][b];[a][b]freezeframes=first=120:last=167:replace=120,\
             drawbox=x=0:y=0:w=iw:h=ih:color=black:t=fill:enable='between(n,240,287)'"
        } else {
            "[0:v]null"
        };
        let (w, h): (u32, u32) = {
            let (a, b) = size.split_once('x').unwrap();
            (a.parse().unwrap(), b.parse().unwrap())
        };
        let st = Command::new("ffmpeg")
            .args(["-loglevel", "error", "-y", "-f", "lavfi", "-i"])
            .arg(format!(
                "color=c=gray:s={}x{}:r=24:d=16,noise=alls=16:allf=t+u,scale={w}:{h}:flags=bilinear",
                w / 2,
                h / 2
            ))
            .args(["-filter_complex", filter, "-c:v", "ffv1"])
            .arg(out)
            .status()
            .expect("ffmpeg must be installed (apt-get install ffmpeg)");
        assert!(st.success());
    };
    noise("640x352", &d.join("left.mkv"), true);
    noise("640x360", &d.join("right.mkv"), false);
    let pole_cfg = d.join("pole.toml");
    let text = common::demo_config_text()
        .replacen("${assets}/data/videos/roadside-along-road-1.mp4", d.join("left.mkv").to_str().unwrap(), 1)
        .replacen("${assets}/data/videos/elevated-along-road-1.mp4", d.join("right.mkv").to_str().unwrap(), 1);
    std::fs::write(&pole_cfg, text).unwrap();

    let port = || std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let (obu_in, merge, http) = (UdpSocket::bind("127.0.0.1:0").unwrap(), port(), port());
    let obu_port = obu_in.local_addr().unwrap().port();
    drop(obu_in);
    let robot_cfg = d.join("robot.toml");
    std::fs::write(
        &robot_cfg,
        format!(
            "station_id = 4242\n[obu]\nlisten = \"udp://127.0.0.1:{obu_port}\"\nsend = \"udp://127.0.0.1:9\"\n\
             [map]\nrobot = [52.2670, 10.52129]\nroad = [[52.26707, 10.51880], [52.26707, 10.52390]]\nzod_length_m = 10.0\n\
             [fusion]\nspeed_limit_kmh = 4.0\n\
             [merge]\nlisten = \"udp://127.0.0.1:{merge}\"\n[telemetry]\nlisten = \"127.0.0.1:{http}\"\n"
        ),
    )
    .unwrap();
    let cfg = moderator::config::RobotConfig::load(&robot_cfg).unwrap();
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let task = rt.spawn(moderator::runner::run(cfg, stop_rx));
    let state_url = format!("http://127.0.0.1:{http}/live/state.json");
    let t0 = Instant::now();
    while ureq::get(&state_url).call().is_err() {
        assert!(t0.elapsed() < Duration::from_secs(20), "the moderator's telemetry never came up");
        std::thread::sleep(Duration::from_millis(100));
    }
    let mut pole = common::polecam()
        .args(["run", "--obu", &format!("udp://127.0.0.1:{obu_port}")])
        .arg("--config")
        .arg(&pole_cfg)
        .env("RUST_LOG", "info")
        .env("NO_COLOR", "1")
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(d.join("pole.txt")).unwrap())
        .spawn()
        .unwrap();
    // A merge signalled throughout; the robot's state sampled every 100 ms: (second of day UTC,
    // SAFE, reason).
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut samples: Vec<(f64, bool, String)> = Vec::new();
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(90) && pole.try_wait().unwrap().is_none() {
        let _ = tx.send_to(br#"{"merge": true}"#, ("127.0.0.1", merge));
        if let Ok(r) = ureq::get(&state_url).call() {
            let s: serde_json::Value = r.into_json().unwrap();
            let now = &s["now"];
            if now["merge"] == true {
                samples.push((
                    second_of_day(std::time::SystemTime::now()),
                    now["state"] == "SAFE",
                    now["reason"].as_str().unwrap_or("").to_string(),
                ));
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let _ = pole.wait();
    let _ = stop_tx.send(true);
    let _ = rt.block_on(task);
    let log = std::fs::read_to_string(d.join("pole.txt")).unwrap();
    let at =
        |said: &str| -> Vec<f64> { log.lines().filter(|l| l.contains(said)).filter_map(log_second_of_day).collect() };
    let (raised, cleared) = (
        [at("camera 'left': frozen at frame"), at("camera 'left': dark or covered at frame")].concat(),
        at("camera 'left': sees again"),
    );
    assert_eq!((raised.len(), cleared.len()), (2, 2), "the pole's log:\n{log}");
    let shown = |from: f64, to: f64| -> Vec<&(f64, bool, String)> {
        samples.iter().filter(|s| s.0 >= from && s.0 <= to).collect()
    };
    // SAFE while both cameras see (before the first fault).
    assert!(shown(0.0, raised[0]).iter().any(|s| s.1), "never SAFE before the fault: {samples:?}");
    for k in 0..2 {
        // STOP from one CPM period (0.2 s) and the link after the fault is known, until it
        // clears: the approach the camera covered is open meanwhile.
        let during = shown(raised[k] + 0.5, cleared[k]);
        assert!(!during.is_empty() && during.iter().all(|s| !s.1), "fault {k}: {during:?}");
        assert!(during.iter().any(|s| s.2.contains("perceived only")), "fault {k}: {during:?}");
        // SAFE again once it sees (the decision's hold-down lets 2 s pass first).
        let next = if k == 0 { raised[1] } else { cleared[1] + 6.0 };
        assert!(shown(cleared[k], next).iter().any(|s| s.1), "fault {k}: never SAFE after it cleared: {samples:?}");
    }
}
