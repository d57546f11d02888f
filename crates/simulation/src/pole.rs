//! The simulated pole's CPM, the one builder every world uses: the objects a world puts in
//! the pole's view (already drawn with the world's own perception errors), as the real
//! pole's CPM carries them — one sensor (id 1), a passenger-car footprint with the pole's
//! stated dimension confidences, sent as an RSU's CPM (TS 103 324, originating RSU container).

use std::time::SystemTime;

use v2x::cpm::{Cpm, ObjectClassKind, ObjectDimensions, PerceivedObjectReport, SensorDescription};
use v2x::units::TimestampIts;
use v2x::GeoPosition;

/// What a world decides about one object the pole sees (the rest of its
/// [`PerceivedObjectReport`] is the pole's fixed practice, filled in by [`pole_cpm`]):
/// position East/North of the pole with its 95 % confidence, velocity once the pole has one.
#[derive(Debug, Clone, Copy)]
pub struct SeenObject {
    pub object_id: u16,
    pub x_m: f64,
    pub y_m: f64,
    pub position_confidence_m: f64,
    pub velocity_mps: Option<(f64, f64)>,
    pub velocity_confidence_mps: f64,
    /// The direction's 95 % confidence (degrees; NaN = the pole does not know it yet).
    pub velocity_direction_confidence_deg: f64,
    pub age_ms: u32,
    pub class: ObjectClassKind,
    pub class_confidence_pct: u8,
}

/// The pole's dimensions of a passenger car (m) and their 95 % confidences.
const CAR: ObjectDimensions =
    ObjectDimensions { length_m: 4.5, width_m: 1.8, length_confidence_m: 0.8, width_confidence_m: 0.2 };

/// The perception regions of a pole whose two cameras look along a road running East–West:
/// a sector each way, `range_m` deep and 90° wide (the real pole's per-camera sector,
/// `polecam::emit::CameraGeometry`), as TS 103 324's SensorInformation states them.
pub fn pole_sensors(range_m: f64) -> Vec<SensorDescription> {
    pole_sensors_along(range_m, 0.0)
}

/// The same for a road whose direction is `road_deg` (CDD CartesianAngle: counter-clockwise
/// from East): one camera along it, one against it (the robot's own definition).
pub fn pole_sensors_along(range_m: f64, road_deg: f64) -> Vec<SensorDescription> {
    moderator::projection::Projector::along_road_sensors(range_m, road_deg)
}

/// The CPM of a pole at `position` about `objects`, measured at `now`, stating `sensors`.
pub fn pole_cpm(
    station_id: u32,
    position: GeoPosition,
    now: SystemTime,
    objects: &[SeenObject],
    sensors: &[SensorDescription],
) -> Cpm {
    let objects: Vec<PerceivedObjectReport> = objects
        .iter()
        .map(|o| PerceivedObjectReport {
            object_id: o.object_id,
            measurement_delta_ms: 0,
            x_m: o.x_m,
            y_m: o.y_m,
            position_confidence_m: o.position_confidence_m,
            velocity_mps: o.velocity_mps,
            velocity_confidence_mps: o.velocity_confidence_mps,
            velocity_direction_confidence_deg: o.velocity_direction_confidence_deg,
            age_ms: o.age_ms,
            class: o.class,
            class_confidence_pct: o.class_confidence_pct,
            sensor_ids: vec![1],
            dimensions: Some(CAR),
            heading_deg: None,
        })
        .collect();
    Cpm {
        station_id,
        reference_time: TimestampIts::from_system_time(now),
        reference_position: position,
        sensors: sensors.to_vec(),
        total_objects: objects.len() as u8,
        objects,
        segment: None,
        originating_rsu: true,
    }
}
