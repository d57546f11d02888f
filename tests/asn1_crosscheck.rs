//! Our UPER bytes against an independent decoder: Python asn1tools compiling the official
//! ETSI modules. It must decode what we encoded to the values we put in, and re-encode it to
//! the same bytes.

mod common;

use serde_json::json;
use v2x::cam::{self, Cam};
use v2x::cpm::{self, Cpm, CpmEncoding, ObjectClassKind, PerceivedObjectReport, SensorDescription};
use v2x::denm::{self, ActionId, Denm, DenmVersion, Termination};
use v2x::units;
use v2x::{GeoPosition, TimestampIts};

fn class_json(c: ObjectClassKind) -> serde_json::Value {
    match c {
        ObjectClassKind::Vehicle(t) => json!(["vehicleSubClass", t]),
        ObjectClassKind::Pedestrian(s) => json!(["vruSubClass", ["pedestrian", s]]),
        ObjectClassKind::Bicyclist(s) => json!(["vruSubClass", ["bicyclistAndLightVruVehicle", s]]),
        ObjectClassKind::Motorcyclist(s) => json!(["vruSubClass", ["motorcyclist", s]]),
        ObjectClassKind::Other => json!(null),
    }
}

/// What the sender put in, in ETSI integer units, computed from the same inputs.
pub fn cpm_expectation(c: &Cpm) -> serde_json::Value {
    json!({
        "station_id": c.station_id,
        "reference_time": c.reference_time.0,
        "lat": units::latitude_to_etsi(c.reference_position.lat_deg),
        "lon": units::longitude_to_etsi(c.reference_position.lon_deg),
        "total_objects": c.total_objects,
        "sensors": c.sensors.iter().map(|s| json!({
            "id": s.sensor_id, "type": s.sensor_type, "range": (s.range_m * 10.0).round() as i64,
            "opening": [units::cartesian_angle_to_etsi(s.opening_start_deg), units::cartesian_angle_to_etsi(s.opening_end_deg)],
        })).collect::<Vec<_>>(),
        "objects": c.objects.iter().map(|o| json!({
            "id": o.object_id,
            "dt": o.measurement_delta_ms,
            "x": units::metres_to_cm(o.x_m, -131_072, 131_071),
            "y": units::metres_to_cm(o.y_m, -131_072, 131_071),
            // CDD V2.2.1: 1500 = "observed for more than 1.5 s".
            "age": o.age_ms.min(1500),
            // Polar (CDD VelocityPolarWithZ): speed in 0.01 m/s, direction in 0.1° counter-
            // clockwise from East, and their confidences (126 = out of range, 127 = unavailable).
            // A speed that rounds to 0 is a standstill: no direction (3601).
            "v": o.velocity_mps.map(|(vx, vy)| {
                let speed = (vx.hypot(vy) * 100.0).round() as i64;
                [speed, if speed == 0 { 3601 } else { ((vy.atan2(vx).to_degrees().rem_euclid(360.0) * 10.0).round() as i64) % 3600 }]
            }),
            "v_conf": o.velocity_mps.map(|(vx, vy)| [
                if o.velocity_confidence_mps.is_nan() { 127 } else if o.velocity_confidence_mps > 1.25 { 126 } else { (o.velocity_confidence_mps * 100.0 - 1e-9).ceil() as i64 },
                if o.velocity_direction_confidence_deg.is_nan() || (vx.hypot(vy) * 100.0).round() == 0.0 { 127 } else if o.velocity_direction_confidence_deg > 12.5 { 126 } else { (o.velocity_direction_confidence_deg * 10.0 - 1e-9).ceil() as i64 },
            ]),
            "class": class_json(o.class),
            "class_conf": o.class_confidence_pct,
        })).collect::<Vec<_>>(),
    })
}

fn sample_cpm() -> Cpm {
    let classes = [
        ObjectClassKind::PASSENGER_CAR,
        ObjectClassKind::BUS,
        ObjectClassKind::HEAVY_TRUCK,
        ObjectClassKind::MOTORCYCLE,
        ObjectClassKind::PEDESTRIAN,
        ObjectClassKind::BICYCLIST,
        ObjectClassKind::Vehicle(14),
    ];
    Cpm {
        station_id: 1001,
        reference_time: TimestampIts::from_unix_ms(1_797_210_000_123),
        reference_position: GeoPosition::new(52.2671, 10.521),
        sensors: vec![
            SensorDescription {
                sensor_id: 1,
                sensor_type: cpm::SENSOR_TYPE_MONOVIDEO,
                range_m: 160.0,
                opening_start_deg: 340.0,
                opening_end_deg: 25.0,
                confidence_pct: 90,
            },
            SensorDescription {
                sensor_id: 2,
                sensor_type: cpm::SENSOR_TYPE_MONOVIDEO,
                range_m: 187.5,
                opening_start_deg: 160.0,
                opening_end_deg: 200.0,
                confidence_pct: 90,
            },
        ],
        objects: (0..30)
            .map(|i| PerceivedObjectReport {
                object_id: 500 + i as u16 * 7,
                measurement_delta_ms: -(i as i32 * 13),
                x_m: if i % 2 == 0 { 4.0 + 2.5 * i as f64 } else { -(4.0 + 2.5 * i as f64) },
                y_m: 0.01 * i as f64,
                position_confidence_m: 1.0 + 0.1 * i as f64,
                velocity_mps: (i % 4 != 0).then(|| (if i % 2 == 0 { -13.9 } else { 11.1 }, 0.05)),
                velocity_confidence_mps: [1.0, 3.0, f64::NAN][i % 3],
                velocity_direction_confidence_deg: [5.0, f64::NAN, 20.0, 0.25][i % 4],
                age_ms: 150 * i as u32,
                class: classes[i % classes.len()],
                class_confidence_pct: 50 + i as u8,
                sensor_ids: vec![1 + (i % 2) as u8],
                dimensions: Some(v2x::cpm::ObjectDimensions {
                    length_m: 4.5,
                    width_m: 1.8,
                    length_confidence_m: 0.8,
                    width_confidence_m: 0.2,
                }),
                heading_deg: None,
            })
            .collect(),
        total_objects: 30,
        segment: None,
        originating_rsu: true,
    }
}

#[test]
fn asn1tools_decodes_and_reencodes_cpm_cam_denm() {
    let mut cases = Vec::new();
    // CPM: 2 sensors, 30 objects of every class we send.
    let c = sample_cpm();
    cases.push(json!({"type": "CPM", "name": "2 sensors 30 objects", "hex": hex(&cpm::encode_cpm(&c, CpmEncoding::Conformant).unwrap()), "expect": cpm_expectation(&c)}));
    // Segmented CPMs: each segment decodes on its own.
    for (i, seg) in cpm::encode_cpm_segmented(&c, 400, CpmEncoding::Conformant).unwrap().iter().enumerate() {
        let d = cpm::decode_cpm(seg).unwrap();
        let mut e = cpm_expectation(&d);
        e["segment"] = json!([d.segment.unwrap().0, d.segment.unwrap().1]);
        cases.push(json!({"type": "CPM", "name": format!("segment {i}"), "hex": hex(seg), "expect": e}));
    }
    // An empty road.
    let empty = Cpm { objects: vec![], total_objects: 0, ..c.clone() };
    cases.push(json!({"type": "CPM", "name": "no objects", "hex": hex(&cpm::encode_cpm(&empty, CpmEncoding::Conformant).unwrap()), "expect": cpm_expectation(&empty)}));

    // CAM: a connected car, and the robot (a special-vehicle station, standing, no heading
    // or confidences stated: unavailable), with and without the low-frequency container and
    // its path history.
    let vehicle = Cam {
        station_id: 77,
        station_type: 5,
        generation_delta_time: 4321,
        position: GeoPosition::new(52.2663, 10.5157),
        heading_deg: Some(271.3),
        heading_confidence_deg: Some(1.0),
        speed_mps: Some(9.35),
        speed_confidence_mps: Some(0.1),
        length_m: Some(4.6),
        width_m: Some(1.8),
        path_history: None,
    };
    let robot = Cam {
        station_id: 4242,
        station_type: cam::station_type::SPECIAL_VEHICLES,
        generation_delta_time: 65_535,
        position: GeoPosition::new(52.2670, 10.5209),
        heading_deg: None,
        heading_confidence_deg: None,
        speed_mps: Some(0.0),
        speed_confidence_mps: None,
        length_m: None,
        width_m: None,
        path_history: None,
    };
    let path = vec![
        cam::PathPoint { lat_deg: 52.26695, lon_deg: 10.52085, age_s: Some(0.8) },
        cam::PathPoint { lat_deg: 52.26690, lon_deg: 10.52080, age_s: None },
    ];
    let robot_lf = Cam { path_history: Some(path), ..robot.clone() };
    for (name, cam, want_path) in [
        ("vehicle", vehicle, json!(null)),
        ("robot", robot, json!(null)),
        // Deltas in 0.1 µdeg from the reference position, then from the point before; 80 × 10 ms.
        ("robot with path history", robot_lf, json!([[-500, -500, 80], [-500, -500, null]])),
    ] {
        cases.push(json!({"type": "CAM", "name": name, "hex": hex(&cam::encode_cam(&cam).unwrap()), "expect": {
            "station_id": cam.station_id, "station_type": cam.station_type, "gdt": cam.generation_delta_time,
            "lat": units::latitude_to_etsi(cam.position.lat_deg), "lon": units::longitude_to_etsi(cam.position.lon_deg),
            "heading": cam.heading_deg.map_or(3601, units::heading_to_etsi), "speed": cam.speed_mps.map_or(16383, units::speed_to_etsi),
            // TS 102 894-2: 0.1° / 1 cm/s steps, 127 = unavailable (a value nobody stated).
            "heading_confidence": cam.heading_confidence_deg.map_or(127, |c| (c * 10.0).round() as u8),
            "speed_confidence": cam.speed_confidence_mps.map_or(127, |c| (c * 100.0).round() as u8),
            "path": want_path,
        }}));
    }

    // DENM: roadworks from an RSU, both versions, and a v2 cancellation.
    for (version, termination) in [
        (DenmVersion::V1, None),
        (DenmVersion::V2, None),
        (DenmVersion::V2, Some(Termination::Cancellation)),
        (DenmVersion::V1, Some(Termination::Negation)),
    ] {
        let d = Denm {
            version,
            station_id: 3003,
            action_id: ActionId { originating_station_id: 3003, sequence_number: 12 },
            detection_time: TimestampIts::from_unix_ms(1_797_210_000_000),
            reference_time: TimestampIts::from_unix_ms(1_797_210_004_500),
            termination,
            event_position: GeoPosition::new(52.2681, 10.5190),
            validity_duration_s: 600,
            transmission_interval_ms: Some(500),
            station_type: 15,
            cause: termination.is_none().then_some((denm::CAUSE_ROADWORKS, 0)),
            information_quality: 3,
        };
        let t = if version == DenmVersion::V1 { "DENM1" } else { "DENM2" };
        cases.push(json!({"type": t, "name": format!("{termination:?}"), "hex": hex(&denm::encode_denm(&d).unwrap()), "expect": {
            "action_id": [3003, 12], "detection_time": d.detection_time.0, "reference_time": d.reference_time.0,
            "validity": 600, "interval": 500,
            "termination": termination.map(|t| match t { Termination::Cancellation => "isCancellation", Termination::Negation => "isNegation" }),
            "cause": d.cause.map(|(a, b)| [a, b]),
        }}));
    }
    let n = cases.len();
    let report = common::crosscheck(&serde_json::Value::Array(cases));
    assert!(report.contains(&format!("crosscheck: {n} passed, 0 failed")), "{report}");
}

#[test]
fn asn1tools_rejects_or_misreads_the_asn1c_dialect() {
    // The asn1c dialect differs from the conformant encoding in exactly one bit; a conformant
    // decoder must not silently accept it as the same message.
    let c = sample_cpm();
    let compat = cpm::encode_cpm(&c, CpmEncoding::Asn1cCompat).unwrap();
    let case = json!([{"type": "CPM", "name": "asn1c dialect", "hex": hex(&compat), "expect": cpm_expectation(&c)}]);
    let out = std::process::Command::new("python3")
        .arg(common::repo().join("tests/asn1/crosscheck.py"))
        .arg("--asn1")
        .arg(common::assets().join("asn1"))
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .and_then(|mut ch| {
            use std::io::Write;
            ch.stdin.take().unwrap().write_all(case.to_string().as_bytes())?;
            ch.wait_with_output()
        })
        .unwrap();
    assert!(!out.status.success(), "asn1tools accepted the non-conformant dialect as the sent CPM");
    // And we still read it, tolerantly.
    let (back, dialect) = cpm::decode_cpm_tolerant(&compat).unwrap();
    assert_eq!(dialect, cpm::CpmDialect::Asn1cCompat);
    assert_eq!(back.objects.len(), 30);
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}
