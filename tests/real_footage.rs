//! Real footage, both demo videos (issue: truthful perception, item 5): no speed above the
//! 70 m/s gate in the reported objects or in the CPMs that went out over UDP, every sent
//! object within its sensor's declared range, and the parked cars of the left video read
//! still (|v| < 1 m/s at the 95th percentile).

mod common;

use std::collections::HashMap;
use std::time::Duration;

use serde_json::Value;
use v2x::message::{decode_datagram, V2xMessage};

#[test]
fn demo_footage_speeds_are_plausible_and_parked_cars_stand_still() {
    let tmp = tempfile::tempdir().unwrap();
    let objects_path = tmp.path().join("objects.jsonl");
    // As fast as the CPU allows: every frame processed (lossless), so the run is the same on
    // every machine; the CPM scheduler still ticks at 5 Hz on the wall clock.
    let config = common::repo().join("configs/demo.toml");
    let args: Vec<&std::ffi::OsStr> = ["run", "--fast", "--frames", "500", "--framing", "btp-b", "--config"]
        .iter()
        .map(std::ffi::OsStr::new)
        .chain([config.as_os_str(), "--objects-out".as_ref(), objects_path.as_os_str()])
        .collect();
    let cpms: Vec<Vec<u8>> =
        common::run_and_receive(&args, Duration::from_secs(300)).into_iter().map(|(_, b)| b).collect();
    let lines: Vec<Value> =
        std::fs::read_to_string(&objects_path).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert!(lines.len() > 500, "only {} object lines", lines.len());
    let mut speeds = 0;
    for l in &lines {
        if let Some(v) = l["speed_mps"].as_f64() {
            assert!(v.abs() <= 70.0, "speed {v} m/s above the gate: {l}");
            assert!(
                l["speed_sd_mps"].as_f64().is_some_and(|sd| sd > 0.0),
                "a speed without its standard deviation: {l}"
            );
            speeds += 1;
        }
    }
    assert!(speeds > 100, "only {speeds} speeds");

    // The CPMs as a receiver gets them.
    assert!(!cpms.is_empty(), "no CPM");
    let mut sent = 0;
    for bytes in &cpms {
        let d = decode_datagram(bytes).unwrap_or_else(|e| panic!("CPM does not decode: {e}"));
        let V2xMessage::Cpm { cpm, .. } = d.message else { panic!("not a CPM") };
        assert!(cpm.originating_rsu, "no originatingRsuContainer");
        let range: HashMap<u8, f64> = cpm.sensors.iter().map(|s| (s.sensor_id, s.range_m)).collect();
        for o in &cpm.objects {
            if let Some((vx, vy)) = o.velocity_mps {
                assert!(vx.hypot(vy) <= 70.0, "CPM object {} at {:.1} m/s", o.object_id, vx.hypot(vy));
            }
            let r = o.x_m.hypot(o.y_m);
            for s in &o.sensor_ids {
                assert!(
                    r <= range[s] + 0.1,
                    "CPM object {} {r:.1} m out, sensor {s} declares {:.1} m",
                    o.object_id,
                    range[s]
                );
            }
            assert!(o.dimensions.is_some(), "CPM object {} without objectDimension", o.object_id);
            sent += 1;
        }
    }
    // How many objects the CPMs carry depends on the machine: with --fast the capture times
    // follow the recording, so on a CPU slower than real time the objects are older than
    // `cpm.max_object_age_ms` when the 5 Hz scheduler looks. The real-time CPM content is
    // checked object by object in tests/pipeline_loopback.rs.

    // Parked cars: left-camera car tracks of at least 2 s whose measured near-face distance
    // stays within 2 m over their life.
    let mut tracks: HashMap<u64, Vec<&Value>> = HashMap::new();
    for l in lines.iter().filter(|l| l["camera"] == "left" && l["class"] == "car") {
        tracks.entry(l["track_id"].as_u64().unwrap()).or_default().push(l);
    }
    let mut parked_speeds: Vec<f64> = Vec::new();
    let mut parked = 0;
    for rows in tracks.values().filter(|r| r.len() >= 48) {
        let d: Vec<f64> = rows.iter().map(|r| r["contact_distance_m"].as_f64().unwrap()).collect();
        let spread =
            d.iter().cloned().fold(f64::NEG_INFINITY, f64::max) - d.iter().cloned().fold(f64::INFINITY, f64::min);
        if spread < 2.0 {
            parked += 1;
            parked_speeds.extend(rows.iter().filter_map(|r| r["speed_mps"].as_f64()).map(f64::abs));
        }
    }
    assert!(parked >= 1 && parked_speeds.len() > 50, "{parked} parked cars, {} speeds", parked_speeds.len());
    parked_speeds.sort_by(f64::total_cmp);
    let p95 = parked_speeds[(parked_speeds.len() * 95) / 100];
    eprintln!(
        "parked cars: {parked}, {} speeds, |v| p95 {p95:.3} m/s; {speeds} speeds in all, {sent} CPM objects",
        parked_speeds.len()
    );
    assert!(p95 < 1.0, "parked cars read {p95:.2} m/s at p95 ({parked} cars, {} speeds)", parked_speeds.len());
}

/// Recordings give the same numbers on every run: the estimators work on the frame's own
/// stream time in integer microseconds (two runs of the same recording once differed in 500 of
/// 620 speeds because a 200 ms interval compared floating-point seconds from a start-time
/// dependent origin).
#[test]
fn the_same_recording_gives_the_same_objects_twice() {
    let tmp = tempfile::tempdir().unwrap();
    let run = |name: &str, extra: &str| -> Vec<Value> {
        let cfg = tmp.path().join(format!("{name}.toml"));
        let text = common::demo_config_text().replace("[geometry]", &format!("[geometry]\n{extra}"));
        std::fs::write(&cfg, text).unwrap();
        let out = tmp.path().join(format!("{name}.jsonl"));
        let status = common::polecam()
            .args(["run", "--fast", "--camera", "left", "--frames", "150", "--config"])
            .arg(&cfg)
            .arg("--objects-out")
            .arg(&out)
            .status()
            .unwrap();
        assert!(status.success());
        std::fs::read_to_string(&out)
            .unwrap()
            .lines()
            .map(|l| {
                let mut v: Value = serde_json::from_str(l).unwrap();
                // The UTC stamp is the wall clock of the run, the one thing that must differ.
                v.as_object_mut().unwrap().remove("t_capture_utc");
                v
            })
            .collect()
    };
    for (name, extra) in [("kalman", ""), ("three-point", "speed_estimator = \"three-point\"")] {
        let (a, b) = (run(&format!("{name}-1"), extra), run(&format!("{name}-2"), extra));
        assert!(a.len() > 100, "{name}: only {} rows", a.len());
        assert_eq!(a, b, "{name}: two runs of the same recording differ");
    }
}
