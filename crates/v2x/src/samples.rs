//! Example messages with every optional part the product uses filled in: the seeds of the
//! fuzzer (`crates/fuzz`), and the fixtures of this crate's tests.

use crate::cam::{station_type, Cam};
use crate::cpm::*;
use crate::denm::*;
use crate::{GeoPosition, TimestampIts};

/// A passenger car's CAM with heading, speed and size.
pub fn sample_cam() -> Cam {
    Cam {
        station_id: 77,
        station_type: station_type::PASSENGER_CAR,
        generation_delta_time: 4321,
        position: GeoPosition::new(52.266_36, 10.515_71),
        heading_deg: Some(271.3),
        speed_mps: Some(9.35),
        speed_confidence_mps: Some(0.1),
        length_m: Some(4.6),
        width_m: Some(1.8),
        path_history: None,
    }
}

/// A road-side unit's CPM with two sensors and `n_objects` objects of varied classes.
pub fn sample_cpm(n_objects: usize) -> Cpm {
    Cpm {
        station_id: 4242,
        reference_time: TimestampIts(657_000_000_123),
        reference_position: GeoPosition {
            lat_deg: 48.137_154,
            lon_deg: 11.576_124,
            altitude_m: Some(519.5),
            semi_major_m: 0.5,
            semi_minor_m: 0.5,
            semi_major_orientation_deg: 0.0,
        },
        sensors: vec![
            SensorDescription { sensor_id: 1, sensor_type: SENSOR_TYPE_MONOVIDEO, range_m: 120.0, opening_start_deg: 10.0, opening_end_deg: 50.0, confidence_pct: 90 },
            SensorDescription { sensor_id: 2, sensor_type: SENSOR_TYPE_MONOVIDEO, range_m: 110.0, opening_start_deg: 190.0, opening_end_deg: 230.0, confidence_pct: 90 },
        ],
        objects: (0..n_objects)
            .map(|i| PerceivedObjectReport {
                object_id: 100 + i as u16,
                measurement_delta_ms: -(i as i32 * 7),
                x_m: 3.25 * i as f64 - 40.0,
                y_m: 61.5 - 2.0 * i as f64,
                position_confidence_m: 1.5,
                velocity_mps: (i % 3 != 0).then(|| (-8.5 + i as f64 * 0.1, 2.25)),
                velocity_confidence_mps: 0.5,
                age_ms: 200 * i as u32,
                class: [ObjectClassKind::PASSENGER_CAR, ObjectClassKind::BUS, ObjectClassKind::HEAVY_TRUCK, ObjectClassKind::MOTORCYCLE, ObjectClassKind::PEDESTRIAN, ObjectClassKind::BICYCLIST][i % 6],
                class_confidence_pct: 80,
                sensor_ids: vec![1 + (i % 2) as u8],
                dimensions: (i % 2 == 0).then_some(ObjectDimensions { length_m: 4.5, width_m: 1.8, length_confidence_m: 0.8, width_confidence_m: 0.2 }),
                heading_deg: (i % 2 == 0).then_some(180.0),
            })
            .collect(),
        total_objects: n_objects as u8,
        segment: None,
        originating_rsu: true,
    }
}

/// A road-works DENM of either version, with a transmission interval.
pub fn sample_denm(version: DenmVersion) -> Denm {
    Denm {
        version,
        station_id: 9001,
        action_id: ActionId { originating_station_id: 9001, sequence_number: 7 },
        detection_time: TimestampIts(700_000_000_000),
        reference_time: TimestampIts(700_000_000_500),
        termination: None,
        event_position: GeoPosition::new(52.2671, 10.5210),
        validity_duration_s: DEFAULT_VALIDITY_S,
        transmission_interval_ms: Some(500),
        station_type: station_type::ROAD_SIDE_UNIT,
        cause: Some((CAUSE_ROADWORKS, 0)),
        information_quality: 3,
    }
}
