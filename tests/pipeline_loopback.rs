//! End to end on real footage: `polecam run` on the demo config sends CPMs over real UDP to a
//! socket of this test. Checks: tracks keep their ids over frames, speeds are finite and
//! plausible, CPMs arrive at 5 Hz ± 10 %, each decodes, their objects are the objects the
//! pipeline reported for the same frames (or coasting tracks, predicted from their last report),
//! and the independent asn1tools decoder reads them.

mod common;

use std::collections::HashMap;
use std::time::{Duration, Instant};

use serde_json::{json, Value};
use v2x::message::{decode_datagram, V2xMessage};

struct Received {
    at: Instant,
    bytes: Vec<u8>,
}

#[test]
fn demo_run_sends_5hz_cpms_matching_the_reported_objects() {
    let tmp = tempfile::tempdir().unwrap();
    let objects_path = tmp.path().join("objects.jsonl");
    let config = common::repo().join("configs/demo.toml");
    let args: Vec<&std::ffi::OsStr> = ["run", "--frames", "110", "--framing", "btp-b", "--config"]
        .iter()
        .map(std::ffi::OsStr::new)
        .chain([config.as_os_str(), "--objects-out".as_ref(), objects_path.as_os_str()])
        .collect();
    let got: Vec<Received> = common::run_and_receive(&args, Duration::from_secs(60))
        .into_iter()
        .map(|(at, bytes)| Received { at, bytes })
        .collect();

    // --- objects: ids persist, speeds plausible ---
    let text = std::fs::read_to_string(&objects_path).unwrap();
    let lines: Vec<Value> = text.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert!(lines.len() > 100, "only {} object lines", lines.len());
    let mut per_track: HashMap<(String, u64), Vec<&Value>> = HashMap::new();
    for l in &lines {
        for key in [
            "camera",
            "track_id",
            "class",
            "class_id",
            "confidence",
            "bbox",
            "s",
            "distance_m",
            "speed_mps",
            "moving",
            "approaching",
            "extrapolated",
            "frame",
            "t_capture_utc",
        ] {
            assert!(l.get(key).is_some(), "key {key} missing in {l}");
        }
        per_track
            .entry((l["camera"].as_str().unwrap().to_string(), l["track_id"].as_u64().unwrap()))
            .or_default()
            .push(l);
    }
    let long_tracks: Vec<_> = per_track.iter().filter(|(_, v)| v.len() >= 20).collect();
    assert!(long_tracks.len() >= 3, "fewer than 3 tracks persist over 20 frames");
    for ((cam, id), obs) in &long_tracks {
        let frames: Vec<u64> = obs.iter().map(|o| o["frame"].as_u64().unwrap()).collect();
        assert!(frames.windows(2).all(|w| w[1] > w[0]), "track {cam}/{id} frames not increasing");
        // A track id belongs to one camera only.
        assert!(
            !per_track.contains_key(&(if cam == "left" { "right" } else { "left" }.to_string(), *id)),
            "id {id} on both cameras"
        );
    }
    let mut plausible = 0;
    for l in &lines {
        if let Some(v) = l["speed_mps"].as_f64() {
            assert!(v.is_finite());
            if !l["extrapolated"].as_bool().unwrap() {
                // Urban roads: nothing inside the calibrated range moves faster than 60 m/s.
                assert!(v.abs() < 60.0, "implausible speed {v} in {l}");
                plausible += 1;
            }
        }
    }
    assert!(plausible > 50, "only {plausible} speeds inside the calibrated range");
    let moving =
        lines.iter().filter(|l| l["moving"].as_bool().unwrap() && !l["extrapolated"].as_bool().unwrap()).count();
    assert!(moving > 10, "no moving vehicles found in the footage");

    // --- CPMs: rate, decoding, content ---
    assert!(got.len() >= 10, "only {} CPMs received", got.len());
    let span = got.last().unwrap().at.duration_since(got[0].at).as_secs_f64();
    let rate = (got.len() - 1) as f64 / span;
    assert!((4.5..=5.5).contains(&rate), "CPM rate {rate:.2} Hz over {span:.1} s");
    let by_key: HashMap<(u64, String), &Value> = lines
        .iter()
        .map(|l| ((l["track_id"].as_u64().unwrap(), l["t_capture_utc"].as_str().unwrap().to_string()), l))
        .collect();
    let mut by_track: HashMap<u64, Vec<&Value>> = HashMap::new();
    for l in &lines {
        by_track.entry(l["track_id"].as_u64().unwrap()).or_default().push(l);
    }
    let mut coasted = 0;
    let mut matched = 0;
    let mut cases = Vec::new();
    let mut both_stated = 0;
    for r in &got {
        let d = decode_datagram(&r.bytes).unwrap_or_else(|e| panic!("CPM does not decode: {e}"));
        let V2xMessage::Cpm { cpm, .. } = d.message else { panic!("not a CPM") };
        assert_eq!(cpm.station_id, 1001);
        // A camera states its sensor only while it delivers frames it can see in (issue 43):
        // never one whose objects are absent from the CPM's sensors.
        assert!(cpm.sensors.len() <= 2);
        if cpm.sensors.len() == 2 {
            both_stated += 1;
        }
        for o in &cpm.objects {
            assert!(
                o.sensor_ids.iter().all(|s| cpm.sensors.iter().any(|d| d.sensor_id == *s)),
                "object {} of an unstated sensor",
                o.object_id
            );
        }
        let mut expect_objects = Vec::new();
        for o in &cpm.objects {
            let t_ms =
                v2x::TimestampIts(cpm.reference_time.0.checked_add_signed(o.measurement_delta_ms as i64).unwrap())
                    .to_unix_ms();
            let t = v2x::units::rfc3339_millis(std::time::UNIX_EPOCH + Duration::from_millis(t_ms));
            // A reported object at that capture time, or a coasting track: sent predicted from
            // its last report (cpm.coast_after_ms 100 .. max_object_age_ms 500 before).
            // A report at that very capture time that is not where the object was sent is a
            // later report of a coasting track: it landed after the CPM's snapshot at the
            // reference time the prediction was made for.
            let at = |l: &Value| {
                (o.x_m - l["east_m"].as_f64().unwrap()).abs() < 0.011
                    && (o.y_m - l["north_m"].as_f64().unwrap()).abs() < 0.011
            };
            let (line, horizon_s) = match by_key.get(&(o.object_id as u64, t.clone())) {
                Some(l) if at(l) => (*l, 0.0),
                _ => {
                    // The report it was predicted from: one 0.1–0.5 s earlier with a speed whose
                    // prediction lands on the sent position (a later report of the same track
                    // may have been processed after the CPM's snapshot).
                    let predicted = |l: &Value, h: f64| {
                        let hd = l["road_heading_deg"].as_f64().unwrap().to_radians();
                        let ds = l["speed_mps"].as_f64().unwrap() * h;
                        ((o.x_m - l["east_m"].as_f64().unwrap() - ds * hd.sin()).powi(2)
                            + (o.y_m - l["north_m"].as_f64().unwrap() - ds * hd.cos()).powi(2))
                        .sqrt()
                    };
                    let from = by_track
                        .get(&(o.object_id as u64))
                        .into_iter()
                        .flatten()
                        .map(|l| (*l, (ms_of_day(&t) - ms_of_day(l["t_capture_utc"].as_str().unwrap())) as f64 / 1000.0))
                        .filter(|(l, h)| {
                            // Same speed (a prediction keeps it) along the road there.
                            let (Some(v), Some((vx, vy))) = (l["speed_mps"].as_f64(), o.velocity_mps) else { return false };
                            let hd = l["road_heading_deg"].as_f64().unwrap().to_radians();
                            (0.099..=0.502).contains(h) && (vx - v * hd.sin()).abs() < 0.011 && (vy - v * hd.cos()).abs() < 0.011
                        })
                        .min_by(|a, b| predicted(a.0, a.1).total_cmp(&predicted(b.0, b.1)))
                        .unwrap_or_else(|| panic!("CPM object {} at {t}: not reported then, and no report 0.1–0.5 s earlier to coast from", o.object_id));
                    coasted += 1;
                    from
                }
            };
            // The object's centre from the ground model, East/North of the pole (the demo's
            // calibration origin is the pole), and its velocity along the road's heading there;
            // a coasting one moved on at its speed for the horizon.
            let h = line["road_heading_deg"].as_f64().unwrap().to_radians();
            let ds = line["speed_mps"].as_f64().unwrap_or(0.0) * horizon_s;
            let (east, north) =
                (line["east_m"].as_f64().unwrap() + ds * h.sin(), line["north_m"].as_f64().unwrap() + ds * h.cos());
            // Times are whole milliseconds: a coasting position may be off by v · 1 ms.
            let tol = 0.011 + if horizon_s > 0.0 { line["speed_mps"].as_f64().unwrap().abs() * 0.002 } else { 0.0 };
            assert!(
                (o.x_m - east).abs() < tol && (o.y_m - north).abs() < tol,
                "object {} position ({:.3}, {:.3}) vs ({east:.3}, {north:.3})",
                o.object_id,
                o.x_m,
                o.y_m
            );
            if horizon_s > 0.0 {
                assert!(
                    o.position_confidence_m >= line["position_confidence_m"].as_f64().unwrap() - 0.01,
                    "object {}: a prediction's confidence must grow",
                    o.object_id
                );
            }
            assert!(
                line["reportable"].as_bool().unwrap(),
                "object {} sent although beyond the reporting range",
                o.object_id
            );
            // The velocity on the air is the direction of travel's speed once the pole knows
            // it, else the converged speed (a stopped car), else none.
            let v = line["travel_speed_mps"].as_f64().or(line["speed_mps"].as_f64());
            if let Some((vx, vy)) = o.velocity_mps {
                assert!(
                    vx.hypot(vy) <= 70.0,
                    "object {}: {:.1} m/s on the air, above the speed gate",
                    o.object_id,
                    vx.hypot(vy)
                );
            }
            match (v, o.velocity_mps) {
                // Polar on the air: 0.01 m/s and 0.1° (≤ 0.0009 · v across the road).
                (Some(v), Some((vx, vy))) => assert!(
                    (vx - v * h.sin()).abs() < 0.011 + 0.001 * v.abs()
                        && (vy - v * h.cos()).abs() < 0.011 + 0.001 * v.abs(),
                    "object {}: ({vx:.3}, {vy:.3}) vs {v:.3} m/s along {:.1}°",
                    o.object_id,
                    h.to_degrees()
                ),
                (None, None) => {}
                other => panic!("object {}: velocity mismatch {other:?}", o.object_id),
            }
            matched += 1;
            // What the pipeline reported, in ETSI units, for the independent decoder (the JSON
            // holds millimetres, so a centimetre may round either way: tolerance 1).
            let class = match line["class_id"].as_u64().unwrap() {
                0 => json!(["vruSubClass", ["pedestrian", 1]]),
                1 => json!(["vruSubClass", ["bicyclistAndLightVruVehicle", 1]]),
                2 => json!(["vehicleSubClass", 5]),
                3 => json!(["vruSubClass", ["motorcyclist", 2]]),
                5 => json!(["vehicleSubClass", 6]),
                7 => json!(["vehicleSubClass", 8]),
                c => panic!("class {c} should not be in a CPM"),
            };
            let cm = |m: f64| (m * 100.0).round() as i64;
            // Confidences at 95 % (1.96 σ), rounded up to the CDD unit; speed confidence 126 =
            // out of range (above 1.25 m/s), 127 = unavailable.
            let pos_conf = (line["position_confidence_m"].as_f64().unwrap() * 100.0 - 1e-7).ceil() as i64;
            let v_conf = line["speed_sd_mps"].as_f64().or(line["travel_speed_sd_mps"].as_f64()).map(|sd| {
                // Above 125 (1.25 m/s) is "out of range", 126.
                let speed = ((1.96 * sd * 100.0 - 1e-7).ceil() as i64).clamp(1, 126);
                // The direction: the lane's, ±5° (50 × 0.1°), once the travel is known; else
                // unavailable (127).
                // A standstill states no direction (127); below 0.01 m/s not compared.
                let moving = v.is_none_or(|v| v.abs() >= 0.01);
                json!([speed, moving.then_some(if line["travel_speed_mps"].is_null() { 127 } else { 50 })])
            });
            let dims = [
                (line["length_m"].as_f64().unwrap() * 10.0).round() as i64,
                (line["width_m"].as_f64().unwrap() * 10.0).round() as i64,
            ];
            let mut want = json!({
                "id": line["track_id"], "x": cm(east), "y": cm(north),
                // Polar: |v| in 0.01 m/s, the direction of travel as a CartesianAngle (0.1°
                // counter-clockwise from East): the road's heading, reversed when approaching.
                // Below 0.01 m/s the record's millimetres cannot tell a standstill (no
                // direction) from a crawl, nor its sign (-0.000): the direction is not compared.
                "v": v.map(|v| json!([cm(v.abs()), (v.abs() >= 0.01).then(|| (((90.0 - line["road_heading_deg"].as_f64().unwrap() - if v < 0.0 { 180.0 } else { 0.0 }).rem_euclid(360.0) * 10.0).round() as i64) % 3600)])),
                "class": class, "dims": dims,
                "pos_conf": pos_conf,
            });
            if horizon_s > 0.0 {
                // Checked above against the prediction; its grown confidences are the emit
                // module's unit test's.
                for k in ["x", "y", "pos_conf"] {
                    want.as_object_mut().unwrap().remove(k);
                }
            }
            // A moving object's heading is its direction of travel: the road's, or the opposite
            // when it approaches (CartesianAngle: counter-clockwise from East, 0.1°).
            if line["moving"].as_bool().unwrap() {
                let travel = line["road_heading_deg"].as_f64().unwrap()
                    + if line["approaching"].as_bool().unwrap() { 180.0 } else { 0.0 };
                want["heading"] = json!(((90.0 - travel).rem_euclid(360.0) * 10.0).round() as i64 % 3600);
            }
            if let (Some(c), true) = (v_conf, horizon_s == 0.0) {
                want["v_conf"] = json!(c);
            }
            expect_objects.push(want);
        }
        cases.push(json!({"type": "CPM", "name": "from polecam run", "hex": r.bytes[4..].iter().map(|b| format!("{b:02x}")).collect::<String>(),
            "expect": {"station_id": 1001, "objects": expect_objects, "tolerance": 1, "rsu": true}}));
    }
    assert!(matched > 20, "only {matched} CPM objects matched");
    // The demo's footage never faults: both cameras are stated except at the start and the end.
    assert!(both_stated as f64 >= 0.8 * got.len() as f64, "both sensors stated in {both_stated} of {} CPMs", got.len());
    println!("{matched} CPM objects matched, {coasted} of them coasting");
    let n = cases.len();
    let report = common::crosscheck(&Value::Array(cases));
    assert!(report.contains(&format!("crosscheck: {n} passed, 0 failed")), "{report}");
}

/// Milliseconds since midnight of an RFC 3339 UTC time `YYYY-MM-DDTHH:MM:SS.mmmZ`.
fn ms_of_day(t: &str) -> i64 {
    let hms = &t[11..23];
    let n = |a: usize, b: usize| hms[a..b].parse::<i64>().unwrap();
    ((n(0, 2) * 60 + n(3, 5)) * 60 + n(6, 8)) * 1000 + n(9, 12)
}
