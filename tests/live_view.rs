//! The live views in a real browser (headless Chromium over WebDriver), as a field engineer
//! opens them: polecam's `/live` during `polecam run --config configs/demo.toml` shows both
//! cameras streaming (frames arrive and change) and an object list that updates; the
//! moderator's `/live` follows a merge signal and the fail-safe STOP.

mod common;

use std::net::UdpSocket;
use std::process::Stdio;
use std::time::{Duration, Instant};

use common::browser::{free_port, Killed, WebDriver};

/// A cheap fingerprint of what an <img> shows now (same origin, so the canvas is readable).
const FINGERPRINT: &str = "const i = document.getElementById(ID); if (!i || !i.naturalWidth) return null;
    const c = document.createElement('canvas'); c.width = i.naturalWidth; c.height = i.naturalHeight;
    const g = c.getContext('2d'); g.drawImage(i, 0, 0);
    const d = g.getImageData(0, 0, c.width, c.height).data; let h = 0;
    for (let k = 0; k < d.length; k += 61) h = (h * 31 + d[k]) | 0;
    return [c.width, c.height, h];";

fn wait_until(what: &str, mut f: impl FnMut() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(25);
    while !f() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(150));
    }
}

#[test]
fn polecam_live_page_streams_both_cameras_and_updates_objects() {
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let cfg = tmp.path().join("demo-live.toml");
    std::fs::write(
        &cfg,
        common::demo_config_text()
            .replace("[obu]\n", &format!("[telemetry]\nlisten = \"127.0.0.1:{port}\"\n\n[obu]\n")),
    )
    .unwrap();
    let run = common::polecam()
        .args(["run", "--frames", "1500", "--config"])
        .arg(&cfg)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let _run = Killed(run);
    let base = format!("http://127.0.0.1:{port}");
    let state = || -> serde_json::Value {
        ureq::get(&format!("{base}/live/state.json")).call().ok().and_then(|r| r.into_json().ok()).unwrap_or_default()
    };
    let cameras = |s: &serde_json::Value| s["cameras"].as_array().cloned().unwrap_or_default();
    // No viewer, no cost: frames are processed while no live frame is rendered.
    wait_until("frames processed on both cameras", || {
        let c = cameras(&state());
        c.len() == 2 && c.iter().all(|c| c["frames_processed"].as_u64().unwrap_or(0) > 10)
    });
    for c in cameras(&state()) {
        assert_eq!(
            (c["viewers"].as_u64(), c["live_frames"].as_u64()),
            (Some(0), Some(0)),
            "rendered without a viewer: {c}"
        );
    }

    let wd = WebDriver::start(&tmp.path().join("chrome-profile"));
    wd.open(&format!("{base}/live"));
    for cam in ["left", "right"] {
        let script = FINGERPRINT.replace("ID", &format!("'cam-{cam}'"));
        let mut first = serde_json::Value::Null;
        wait_until(&format!("camera {cam}'s first frame"), || {
            first = wd.eval(&script);
            !first.is_null()
        });
        assert!(first[0].as_u64().unwrap() >= 320, "{cam}: {first}");
        // The stream goes on: the picture changes (traffic moves, the overlay follows).
        wait_until(&format!("camera {cam}'s picture to change"), || {
            let now = wd.eval(&script);
            !now.is_null() && now[2] != first[2]
        });
    }
    // Now watched, both cameras render.
    for c in cameras(&state()) {
        assert!(
            c["viewers"].as_u64() >= Some(1) && c["live_frames"].as_u64() > Some(0),
            "watched but not rendered: {c}"
        );
    }
    // The object list fills and changes; health and the CPM line are shown.
    let list = wd.wait_for("#objects", |t| !t.trim().is_empty(), "objects in the list");
    wait_until("the object list to update", || wd.text("#objects") != list);
    assert!(!wd.text("#health").trim().is_empty() && wd.text("#cpm").contains("sent"));
    // The bird's-eye panel is drawn (non-blank canvas).
    let drawn = wd.eval("const c = document.getElementById('bev'); const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; let n = 0; for (let k = 3; k < d.length; k += 4) if (d[k]) n++; return n;");
    assert!(drawn.as_u64().unwrap() > 1000, "bird's-eye panel empty: {drawn}");
    // A screenshot for people (kept in the temp dir; the test does not compare pixels).
    let shot = wd.call("GET", &format!("/session/{}/screenshot", wd.sid), None);
    assert!(shot["value"].as_str().is_some_and(|s| s.len() > 10_000));
}

#[test]
fn moderator_live_page_follows_a_merge_signal_and_the_fail_safe() {
    let tmp = tempfile::tempdir().unwrap();
    let (obu_in, merge, http) = (free_port(), free_port(), free_port());
    let cfg_path = tmp.path().join("robot.toml");
    std::fs::write(
        &cfg_path,
        format!(
            "station_id = 4242\n[obu]\nlisten = \"udp://127.0.0.1:{obu_in}\"\nsend = \"udp://127.0.0.1:9\"\n\
             [map]\nrobot = [52.2670, 10.5210]\nroad = [[52.26707, 10.51880], [52.26707, 10.52390]]\n\
             [merge]\nlisten = \"udp://127.0.0.1:{merge}\"\n[telemetry]\nlisten = \"127.0.0.1:{http}\"\n"
        ),
    )
    .unwrap();
    let cfg = moderator::config::RobotConfig::load(&cfg_path).unwrap();
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let task = rt.spawn(moderator::runner::run(cfg, stop_rx));
    let base = format!("http://127.0.0.1:{http}");
    wait_until("the moderator's telemetry", || ureq::get(&format!("{base}/live/state.json")).call().is_ok());

    // Fresh, empty CPMs and a merge request, from a feeder thread (2: CPMs and merge, 1: merge
    // only, 0: done).
    use std::sync::atomic::{AtomicU8, Ordering};
    let feeding = std::sync::Arc::new(AtomicU8::new(2));
    let f = feeding.clone();
    let feeder = std::thread::spawn(move || {
        let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
        let src = v2x::framing::GnSource::new(1001, 15, v2x::GeoPosition::new(52.2671, 10.5210));
        let mut buf = Vec::new();
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(60) && f.load(Ordering::Relaxed) > 0 {
            if f.load(Ordering::Relaxed) == 2 {
                let c = v2x::cpm::Cpm {
                    station_id: 1001,
                    reference_time: v2x::TimestampIts::from_system_time(std::time::SystemTime::now()),
                    reference_position: src.position,
                    // The pole states it perceives 400 m each way along the (east-west) road:
                    // the empty road is known to be empty.
                    sensors: moderator::projection::Projector::along_road_sensors(400.0, 0.0),
                    objects: vec![],
                    total_objects: 0,
                    segment: None,
                    originating_rsu: false,
                };
                let bytes = v2x::cpm::encode_cpm(&c, v2x::cpm::CpmEncoding::Conformant).unwrap();
                v2x::framing::frame_into(
                    &mut buf,
                    v2x::framing::Framing::BtpB,
                    v2x::framing::MessageKind::Cpm,
                    &bytes,
                    &src,
                    v2x::TimestampIts(0),
                )
                .unwrap();
                let _ = tx.send_to(&buf, ("127.0.0.1", obu_in));
            }
            let _ = tx.send_to(br#"{"merge": true}"#, ("127.0.0.1", merge));
            std::thread::sleep(Duration::from_millis(100));
        }
    });

    let wd = WebDriver::start(&tmp.path().join("chrome-profile"));
    wd.open(&format!("{base}/live"));
    wd.wait_for("#merge", |t| t == "merge requested", "the merge request on the page");
    wd.wait_for("#state", |t| t == "SAFE", "SAFE with an empty road");
    wd.wait_for("#rates", |t| t.contains("CPM") && !t.contains("CPM 0,"), "a CPM rate");
    // The pole goes silent while the merge request goes on: the fail-safe STOP shows.
    feeding.store(1, Ordering::Relaxed);
    wd.wait_for("#state", |t| t.starts_with("DANGER"), "the fail-safe STOP on the page");
    assert!(wd.text("#reason").contains("fail-safe"), "{}", wd.text("#reason"));
    let red = "const c = document.getElementById('timeline'); const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; let n = 0; for (let k = 0; k < d.length; k += 4) if (d[k] > 200 && d[k+1] < 80) n++; return n;";
    wait_until("the STOP in the timeline", || wd.eval(red).as_u64().unwrap_or(0) > 0);
    drop(wd);
    feeding.store(0, Ordering::Relaxed);
    let _ = feeder.join();
    let _ = stop_tx.send(true);
    rt.block_on(task).unwrap().unwrap();
}
