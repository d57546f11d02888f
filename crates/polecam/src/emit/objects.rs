//! What goes into a CPM: each road object as a perceived-object report in the CPM's frame,
//! the reference time, the coasting of briefly missed tracks to it, and the whole message.

use super::*;

/// a − b in whole milliseconds, as the difference of the two times each truncated to the
/// millisecond the way TimestampIts is: reference time + delta then names the object's own
/// millisecond exactly.
pub(super) fn utc_delta_ms(a: SystemTime, b: SystemTime) -> i64 {
    v2x::units::unix_ms(a) as i64 - v2x::units::unix_ms(b) as i64
}

/// measurementDeltaTime of an object against the reference capture. From the UTC stamps (so
/// that reference + delta names the object's own millisecond), unless the two disagree with the
/// monotonic clock by more than 50 ms: then the wall clock was stepped (NTP) between the two
/// captures and the monotonic difference is the truth.
pub fn measurement_delta_ms(object: &CaptureTime, reference: &CaptureTime) -> i64 {
    let by_utc = utc_delta_ms(object.utc, reference.utc);
    let by_mono = if object.mono >= reference.mono {
        object.mono.duration_since(reference.mono).as_millis() as i64
    } else {
        -(reference.mono.duration_since(object.mono).as_millis() as i64)
    };
    if (by_utc - by_mono).abs() > 50 {
        by_mono
    } else {
        by_utc
    }
}

/// One perceived object for a CPM whose reference capture is `reference`.
pub fn object_report(
    o: &RoadObject,
    camera: &CameraGeometry,
    reference: &CaptureTime,
) -> Option<PerceivedObjectReport> {
    let class = ObjectClassKind::of(o.class?);
    let (de, dn) = o.direction;
    // The velocity goes out polar: the speed with its confidence, and the direction of travel
    // along the lane with its own — stated as soon as the estimator knows which way the track
    // moves (`travel`), while the speed's 95 % interval is still far wider than the 1.25 m/s
    // the CDD's SpeedConfidence can carry. A converged speed whose sign is not known (a
    // stopped car) goes out without a direction (unavailable).
    let (velocity_mps, velocity_confidence_mps, velocity_direction_confidence_deg) = match (o.travel, o.speed_mps) {
        (Some(t), _) => {
            let conf = o.speed_confidence_mps().unwrap_or(crate::types::Z95 * t.speed_sd_mps);
            (Some((t.speed_mps * de, t.speed_mps * dn)), conf, v2x::cpm::LANE_HEADING_CONFIDENCE_DEG)
        }
        // NaN = unavailable (the three-point estimator has no variance).
        (None, Some(v)) => (Some((v * de, v * dn)), o.speed_confidence_mps().unwrap_or(f64::NAN), f64::NAN),
        (None, None) => (None, f64::NAN, f64::NAN),
    };
    Some(PerceivedObjectReport {
        object_id: o.track_id,
        measurement_delta_ms: measurement_delta_ms(&o.captured, reference) as i32,
        x_m: o.east_m + camera.origin_offset_m.0,
        y_m: o.north_m + camera.origin_offset_m.1,
        position_confidence_m: o.position_confidence_m(),
        velocity_mps,
        velocity_confidence_mps,
        velocity_direction_confidence_deg,
        // CDD objectAge: from the first detection to the CPM's reference time.
        age_ms: measurement_delta_ms(reference, &o.first_seen).clamp(0, u32::MAX as i64) as u32,
        class,
        class_confidence_pct: (o.confidence * 100.0).round().clamp(1.0, 100.0) as u8,
        sensor_ids: vec![o.camera.sensor_id],
        dimensions: Some(v2x::cpm::ObjectDimensions {
            length_m: o.dimensions.length_m,
            width_m: o.dimensions.width_m,
            length_confidence_m: v2x::cpm::Z95 * o.dimensions.length_sd_m,
            width_confidence_m: v2x::cpm::Z95 * o.dimensions.width_sd_m,
        }),
        // The vehicle's heading is its direction of travel along the lane: known once it moves.
        heading_deg: o.moving.then(|| {
            if o.approaching {
                v2x::units::cartesian_from_vector(-de, -dn)
            } else {
                v2x::units::cartesian_from_vector(de, dn)
            }
        }),
    })
}

pub(super) fn included(cfg: &EmitConfig, o: &RoadObject) -> bool {
    let confirmed = o.travel.is_some()
        || o.speed_mps.is_some()
        || o.distance_m > cfg.confirm_within_m
        || o.tracked_s >= cfg.confirm_track.as_secs_f64();
    o.reportable
        && confirmed
        && (cfg.include_stationary || o.moving || o.speed_mps.is_none())
        && cfg.cameras.iter().any(|c| c.sensor_id == o.camera.sensor_id)
}

/// The CPM's reference time: the capture time of the newest frame among the objects included
/// (or of the newest frame seen, when none is). When the cameras kept looking but saw none of
/// the included objects for longer than `coast_after` (all of them occluded or missed), the
/// newest frame is the reference and the objects coast to it: the CPM then says what the pole
/// believes at the last instant it looked, instead of repeating an older reference time with
/// the same objects (TS 103 324 V2.1.1 §6.1: a CPM describes the perception at its reference
/// time, and a copy would claim a new observation that never happened).
pub fn reference_capture(cfg: &EmitConfig, objects: &[RoadObject], newest_frame: Option<CaptureTime>) -> CaptureTime {
    let newest_object =
        objects.iter().filter(|o| included(cfg, o)).map(|o| o.captured).max_by(|a, b| a.mono.cmp(&b.mono));
    match (newest_object, newest_frame) {
        (Some(o), Some(f)) if f.mono.saturating_duration_since(o.mono) > cfg.coast_after => f,
        (Some(o), _) => o,
        (None, Some(f)) => f,
        (None, None) => CaptureTime::now(),
    }
}

/// The acceleration a coasting vehicle may have added (m/s²): what its prediction's confidence
/// grows by (the moderator's fusion assumes the same 3 m/s² bound).
pub const COAST_ACCEL_MPS2: f64 = 3.0;

/// Coasting: every included object not observed for more than `cfg.coast_after` before the
/// reference time is predicted to it along the road — constant speed, position σ² grown by
/// (σ_v·h)² + (½·a·h²)² and speed σ² by (a·h)² for the horizon h — and stamped with the
/// reference capture, so that its state is as fresh as the CPM's. An object without a speed
/// yet (a track younger than the speed estimator's first sample) cannot be predicted: missed
/// that long, it is withheld from the CPM until it is seen again (mostly a detection that
/// flickered; it stays in the table). `horizons_ms` gets (track id, h) of each coasted
/// object; returns how many were withheld.
pub fn coast_to_reference(
    cfg: &EmitConfig,
    objects: &mut [RoadObject],
    reference: CaptureTime,
    horizons_ms: &mut Vec<(u16, f64)>,
) -> usize {
    horizons_ms.clear();
    let mut withheld = 0;
    for o in objects.iter_mut().filter(|o| included(cfg, o)) {
        let h_s = reference.mono.saturating_duration_since(o.captured.mono).as_secs_f64();
        if h_s <= cfg.coast_after.as_secs_f64() {
            continue;
        }
        let Some(v) = o.speed_mps else {
            o.reportable = false;
            withheld += 1;
            continue;
        };
        let ds = v * h_s;
        o.distance_m += ds;
        o.contact_distance_m += ds;
        o.east_m += o.direction.0 * ds;
        o.north_m += o.direction.1 * ds;
        let sv = o.speed_sd_mps.unwrap_or(0.0);
        let a = COAST_ACCEL_MPS2;
        o.distance_sd_m = (o.distance_sd_m.powi(2) + (sv * h_s).powi(2) + (0.5 * a * h_s * h_s).powi(2)).sqrt();
        o.speed_sd_mps = o.speed_sd_mps.map(|sd| (sd * sd + (a * h_s).powi(2)).sqrt());
        o.captured = reference;
        // A prediction that leaves its sensor's region is not sent (no CPM object lies outside
        // the sensor information it names, TS 103 324 clause 6.1.3.4).
        if let Some(cam) = cfg.cameras.iter().find(|c| c.sensor_id == o.camera.sensor_id) {
            if (o.east_m + cam.origin_offset_m.0).hypot(o.north_m + cam.origin_offset_m.1) > cam.sensor.range_m {
                o.reportable = false;
                continue;
            }
        }
        horizons_ms.push((o.track_id, h_s * 1e3));
    }
    withheld
}

/// Builds the CPM of one cycle, with the reference time of [`reference_capture`].
/// Only the sensors in `perceiving` are stated, and only their objects sent: a camera that
/// cannot see claims no region, so that a receiver reads "not seen" there rather than "nothing
/// there" (TS 103 324 §6.1.3.4: the sensor information container describes what the sensor
/// perceives; a CPM may state fewer sensors than the station has). A camera partly covered
/// claims the sector of what it still sees ([`CameraGeometry::narrowed`]).
pub fn build_cpm(
    cfg: &EmitConfig,
    objects: &[RoadObject],
    newest_frame: Option<CaptureTime>,
    perceiving: &[(u8, crate::types::SeenSpan)],
) -> Cpm {
    let cameras: Vec<CameraGeometry> = cfg
        .cameras
        .iter()
        .filter_map(|c| perceiving.iter().find(|&&(id, _)| id == c.sensor_id).and_then(|&(_, span)| c.narrowed(span)))
        .collect();
    let included: Vec<&RoadObject> = objects
        .iter()
        .filter(|o| included(cfg, o) && cameras.iter().any(|c| c.sensor_id == o.camera.sensor_id))
        .collect();
    let reference = reference_capture(cfg, objects, newest_frame);
    let reports: Vec<PerceivedObjectReport> = included
        .iter()
        .filter_map(|o| {
            let cam = cameras.iter().find(|c| c.sensor_id == o.camera.sensor_id)?;
            // Never an object outside the region its sensor declares, measured or coasted: a
            // receiver reads the sector as where this sensor can see (TS 103 324 §7.6.3).
            object_report(o, cam, &reference).filter(|r| cam.contains(r.x_m, r.y_m))
        })
        .take(255)
        .collect();
    Cpm {
        station_id: cfg.station_id,
        reference_time: TimestampIts::from_system_time(reference.utc),
        reference_position: cfg.pole,
        sensors: cameras.into_iter().map(|c| c.sensor).collect(),
        total_objects: reports.len() as u8,
        objects: reports,
        segment: None,
        originating_rsu: true,
    }
}
