//! The interactive calibration page in a real browser: headless Chromium driven over the W3C
//! WebDriver protocol (Debian's chromium + chromium-driver). Clicks in, calibration file out.

mod common;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

use common::browser::{Killed, WebDriver};
use serde_json::json;

#[test]
fn clicks_in_calibration_file_out() {
    let tmp = tempfile::tempdir().unwrap();
    let repo = common::repo();
    // The demo's left camera: frame 100, and six of the derived points (their pixels are what
    // the engineer clicks; the page only gets lat/lon).
    let frame = tmp.path().join("frame.png");
    common::extract_frame(&common::assets().join("data/videos/roadside-along-road-1.mp4"), 100, &frame);
    let all = std::fs::read_to_string(repo.join("calibration/left-points.csv")).unwrap();
    // The calibrated lane's points (lane 0): the page calibrates one lane.
    let rows: Vec<Vec<f64>> = all
        .lines()
        .filter(|l| l.starts_with(|c: char| c.is_ascii_digit()))
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect::<Vec<f64>>())
        .filter(|r| r[4] == 0.0)
        .collect();
    let pick: Vec<&Vec<f64>> = [0usize, 6, 12, 18, 24, 30].iter().map(|&i| &rows[i]).collect();
    let csv = tmp.path().join("gps.csv");
    std::fs::write(
        &csv,
        format!("lat,lon\n{}", pick.iter().map(|r| format!("{},{}\n", r[0], r[1])).collect::<String>()),
    )
    .unwrap();
    let out = tmp.path().join("left.toml");

    let mut wizard = Command::new(env!("CARGO_BIN_EXE_polecam"))
        .args([
            "calibrate",
            "--interactive",
            "--port",
            "0",
            "--origin",
            "52.2671,10.5210",
            "--camera",
            "left",
            "--frame",
        ])
        .arg(&frame)
        .arg("--points")
        .arg(&csv)
        .arg("--out")
        .arg(&out)
        .arg("--report")
        .arg(tmp.path().join("report"))
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = String::new();
    BufReader::new(wizard.stdout.take().unwrap()).read_line(&mut first).unwrap();
    let page = first
        .split_whitespace()
        .find(|w| w.starts_with("http://"))
        .unwrap_or_else(|| panic!("no URL in {first:?}"))
        .to_string();
    let _wizard = Killed(wizard);

    let wd = WebDriver::start(&tmp.path().join("chrome-profile"));
    let sid = wd.sid.clone();
    wd.open(&page);
    wd.wait_for("#status", |t| t.starts_with("ready"), "the page to load the frame");

    let canvas =
        wd.call("POST", &format!("/session/{sid}/element"), Some(json!({"using": "css selector", "value": "#frame"})));
    let canvas_ref = canvas["value"].clone();
    let canvas_id = canvas_ref.as_object().unwrap().values().next().unwrap().as_str().unwrap().to_string();
    let rect = wd.call("GET", &format!("/session/{sid}/element/{canvas_id}/rect"), None)["value"].clone();
    let (cw, ch) = (rect["width"].as_f64().unwrap(), rect["height"].as_f64().unwrap());
    let click = |u: f64, v: f64| {
        // W3C actions: offsets from the element's centre; the canvas has a 1 px border.
        let (x, y) = ((u + 1.0 - cw / 2.0).round() as i64, (v + 1.0 - ch / 2.0).round() as i64);
        wd.call(
            "POST",
            &format!("/session/{sid}/actions"),
            Some(json!({"actions": [{"type": "pointer", "id": "mouse", "parameters": {"pointerType": "mouse"},
            "actions": [{"type": "pointerMove", "duration": 0, "origin": canvas_ref, "x": x, "y": y},
                        {"type": "pointerDown", "button": 0}, {"type": "pointerUp", "button": 0}]}]})),
        );
        wd.call("DELETE", &format!("/session/{sid}/actions"), None);
    };
    // The reference line of calibration/left.toml's first and last points (camera end first)…
    click(470.0, 351.0);
    click(232.0, 116.0);
    wd.wait_for("#status", |t| t.contains("point 1"), "the prompt for point 1");
    // …then the vehicle at each GPS point.
    for (i, r) in pick.iter().enumerate() {
        click(r[2], r[3]);
        if i + 1 < pick.len() {
            wd.wait_for("#status", |t| t.contains(&format!("point {}", i + 2)), "the next prompt");
        }
    }
    let fit = wd.wait_for("#fit", |t| t.starts_with("chosen"), "a live fit");
    assert!(fit.contains("RMSE"), "{fit}");
    let save =
        wd.call("POST", &format!("/session/{sid}/element"), Some(json!({"using": "css selector", "value": "#save"})));
    let save_id = save["value"].as_object().unwrap().values().next().unwrap().as_str().unwrap().to_string();
    wd.call("POST", &format!("/session/{sid}/element/{save_id}/click"), Some(json!({})));
    wd.wait_for("#status", |t| t.starts_with("saved"), "the save");

    // The file is a calibration the pipeline loads, and it puts the clicked points where the
    // GPS says they are (two-segment line instead of the demo's four: within a few metres).
    let cal = polecam::geometry::Calibration::load(&out).unwrap();
    assert_eq!(cal.camera, "left");
    for r in &pick {
        let d_gps = v2x::geo::geodesic_distance_m(52.2671, 10.5210, r[0], r[1]);
        let (_, d, _) = cal.distance_at_pixel(r[2], r[3]);
        assert!((d - d_gps).abs() < 0.15 * d_gps + 1.0, "pixel ({}, {}): {d:.1} m vs GPS {d_gps:.1} m", r[2], r[3]);
    }
    assert!(tmp.path().join("report/overlay.png").is_file() && tmp.path().join("report/fit.png").is_file());
}
