//! Collective Perception Message, ETSI TS 103 324 V2.1.1 (release 2), typed.
//!
//! [`Cpm`] is our own plain description of one CPM: the pole's reference position and time,
//! one [`SensorDescription`] per camera and one [`PerceivedObjectReport`] per track. It is turned
//! into the generated `c-its-parser` types (whose containers are untyped open types) and encoded
//! with rasn's UPER codec; decoding goes the other way. Rules the generated code does not enforce
//! are enforced here: every perceived object carries an `objectId`; the vehicle sub-class is one
//! of {0, 5..11, 14} (CDD V2.2.1 `ObjectClass.vehicleSubClass`); at most 8 containers.
//!
//! Interoperability (TS 103 324 V2.1.1 clause 6.2 vs. asn1c stacks): Vanetza and ROS
//! `etsi_its_messages` lost the extension marker of `WrappedCpmContainers SIZE(1..8,...)` and write
//! the container count without the extension bit. [`CpmEncoding::Asn1cCompat`] writes that form on
//! request, and [`decode_cpm_tolerant`] accepts it on receive.

use crate::road_class::RoadClass;
use c_its_parser::standards::cpm_2_1_1::cpm_pdu_descriptions as pdu;
use serde::Serialize;

mod asn;
mod dialect;
mod segment;

use asn::{from_asn, to_asn};
use dialect::{container_count_ext_bit_offset, remove_bit};
pub use dialect::{decode_cpm_tolerant, CpmDialect};
pub use segment::encode_cpm_segmented;

use crate::units::TimestampIts;
use crate::{GeoPosition, V2xError};

/// ItsPduHeader.messageId of a CPM (CDD V2.2.1 MessageId: cpm(14)).
pub const MESSAGE_ID_CPM: u8 = 14;
/// ItsPduHeader.protocolVersion of release-2 CPMs (TS 103 324 V2.1.1 annex A).
pub const PROTOCOL_VERSION_CPM: u8 = 2;
/// CDD SensorType monovideo(3).
pub const SENSOR_TYPE_MONOVIDEO: u8 = 3;
/// The CDD's confidences are at the 95 % level: 1.96 standard deviations of a normal error.
pub const Z95: f64 = 1.96;
/// The heading confidence sent with a lane-following heading (degrees, 95 %): a stated
/// assumption — vehicles follow the lane within ±5° outside lane changes.
pub const LANE_HEADING_CONFIDENCE_DEG: f64 = 5.0;

/// The CDD `TrafficParticipantType` values that `ObjectClass.vehicleSubClass` admits.
pub const VEHICLE_SUBCLASSES_ALLOWED: [u8; 9] = [0, 5, 6, 7, 8, 9, 10, 11, 14];

/// How the list of CPM containers is written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum CpmEncoding {
    /// Standard-conformant UPER (asn1tools, pycrate and rasn agree).
    #[default]
    Conformant,
    /// Container count written without the extension bit, as asn1c-based stacks expect.
    /// Not conformant: only for talking to Vanetza / ROS etsi_its_messages receivers.
    Asn1cCompat,
}

/// What an object is, in the words of CDD V2.2.1 `ObjectClass`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectClassKind {
    /// `vehicleSubClass` with a `TrafficParticipantType` from [`VEHICLE_SUBCLASSES_ALLOWED`].
    Vehicle(u8),
    /// `vruSubClass: pedestrian` with its VruSubProfilePedestrian (0 = unavailable).
    Pedestrian(u8),
    /// `vruSubClass: bicyclistAndLightVruVehicle` (1 = bicyclist).
    Bicyclist(u8),
    /// `vruSubClass: motorcyclist` (2 = motorcycle).
    Motorcyclist(u8),
    /// A class this layer does not model (animal, group, other); kept for decode only.
    Other,
}

impl ObjectClassKind {
    pub const PASSENGER_CAR: Self = Self::Vehicle(5);
    pub const BUS: Self = Self::Vehicle(6);
    pub const HEAVY_TRUCK: Self = Self::Vehicle(8);
    pub const PEDESTRIAN: Self = Self::Pedestrian(1);
    pub const BICYCLIST: Self = Self::Bicyclist(1);
    pub const MOTORCYCLE: Self = Self::Motorcyclist(2);

    pub const LIGHT_TRUCK: Self = Self::Vehicle(7);

    /// The CPM object class of a road user. Motorcycles are VRUs in release 2
    /// (`vehicleSubClass` excludes TrafficParticipantType motorcycle(4)), so they go to
    /// `vruSubClass.motorcyclist`; a van is a lightTruck(7), a truck a heavyTruck(8).
    pub fn of(class: RoadClass) -> Self {
        match class {
            RoadClass::Pedestrian => Self::PEDESTRIAN,
            RoadClass::Bicycle => Self::BICYCLIST,
            RoadClass::Motorcycle => Self::MOTORCYCLE,
            RoadClass::Car => Self::PASSENGER_CAR,
            RoadClass::Van => Self::LIGHT_TRUCK,
            RoadClass::Bus => Self::BUS,
            RoadClass::Truck => Self::HEAVY_TRUCK,
        }
    }

    /// The road user a received class names, where it names one of [`RoadClass`]: the inverse
    /// of [`Self::of`], and a sender's other vehicle sub-classes read as their nearest kind
    /// (special vehicles as cars, trailers and trams as trucks); an unknown(0) vehicle names
    /// none.
    pub fn road_class(&self) -> Option<RoadClass> {
        match *self {
            Self::Pedestrian(_) => Some(RoadClass::Pedestrian),
            Self::Bicyclist(_) => Some(RoadClass::Bicycle),
            Self::Motorcyclist(_) => Some(RoadClass::Motorcycle),
            Self::Vehicle(6) => Some(RoadClass::Bus),
            Self::Vehicle(7) => Some(RoadClass::Van),
            Self::Vehicle(8 | 9 | 11) => Some(RoadClass::Truck),
            Self::Vehicle(0) => None,
            Self::Vehicle(_) => Some(RoadClass::Car),
            Self::Other => None,
        }
    }
}

/// CDD V2.2.1 PerceivedObject.objectAge is `DeltaTimeMilliSecondSigned (0..2047)`, but its
/// definition says "value 1500 indicates that the object has been observed for more than
/// 1.5 s": ages beyond are sent as 1500, and 1501..2047 are never used.
pub const OBJECT_AGE_CAP_MS: u32 = 1500;

/// One camera (or other sensor) of the sending station.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SensorDescription {
    pub sensor_id: u8,
    pub sensor_type: u8,
    /// Perception region: a radial sector from the reference position.
    pub range_m: f64,
    /// Sector bounds as CDD CartesianAngle (degrees, counter-clockwise from East).
    pub opening_start_deg: f64,
    pub opening_end_deg: f64,
    /// Homogeneous confidence of the region (percent, 1..100).
    pub confidence_pct: u8,
}

/// One perceived object, already in the CPM's frame: x East, y North from the reference position.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PerceivedObjectReport {
    pub object_id: u16,
    /// Measurement time minus the CPM reference time (ms, -2048..2047).
    pub measurement_delta_ms: i32,
    pub x_m: f64,
    pub y_m: f64,
    /// 95 % confidence of x and y (m).
    pub position_confidence_m: f64,
    /// Velocity East/North (m/s); `None` = not sent. Sent as `polarVelocity` (CDD V2.2.1
    /// VelocityPolarWithZ): the speed and the direction of travel, each with its own
    /// confidence, so that a receiver learns which way an object moves before its speed is
    /// known to within the 1.25 m/s the CDD's SpeedConfidence can carry.
    pub velocity_mps: Option<(f64, f64)>,
    /// 95 % confidence of the speed, the velocity's magnitude (m/s); NaN = unavailable, +∞ =
    /// out of range (more than 1.25 m/s). A received `cartesianVelocity` gives the wider of
    /// its two components' confidences.
    pub velocity_confidence_mps: f64,
    /// 95 % confidence of the velocity's direction (degrees); NaN = unavailable (the direction
    /// says nothing: an object whose direction of travel is not known), +∞ = out of range
    /// (more than 12.5°). A received `cartesianVelocity` has none (NaN).
    pub velocity_direction_confidence_deg: f64,
    /// Time since the object was first seen (ms); sent capped at [`OBJECT_AGE_CAP_MS`].
    pub age_ms: u32,
    pub class: ObjectClassKind,
    pub class_confidence_pct: u8,
    pub sensor_ids: Vec<u8>,
    /// objectDimensionX (length) and objectDimensionY (width) with their 95 % confidences.
    pub dimensions: Option<ObjectDimensions>,
    /// The object's heading as a CartesianAngle (degrees counter-clockwise from East, the
    /// CPM's x axis): `angles.zAngle`.
    pub heading_deg: Option<f64>,
}

/// An object's planar size (m) and its 95 % confidences (m).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ObjectDimensions {
    pub length_m: f64,
    pub width_m: f64,
    pub length_confidence_m: f64,
    pub width_confidence_m: f64,
}

/// A whole CPM in our terms.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Cpm {
    pub station_id: u32,
    pub reference_time: TimestampIts,
    pub reference_position: GeoPosition,
    pub sensors: Vec<SensorDescription>,
    pub objects: Vec<PerceivedObjectReport>,
    /// Total number of perceived objects in this cycle (≥ objects.len() when segmented).
    pub total_objects: u8,
    /// (this message number, total messages) when a cycle is split, each 1..8.
    pub segment: Option<(u8, u8)>,
    /// Whether the message carries the originatingRsuContainer (it comes from a roadside
    /// station, TS 103 324 V2.1.1 clause 6.1.3.3).
    pub originating_rsu: bool,
}

/// Encodes a [`Cpm`] to UPER bytes.
pub fn encode_cpm(cpm: &Cpm, encoding: CpmEncoding) -> Result<Vec<u8>, V2xError> {
    let asn = to_asn(cpm)?;
    let bytes = rasn::uper::encode(&asn).map_err(|e| V2xError::Encode(format!("CPM: {e}")))?;
    match encoding {
        CpmEncoding::Conformant => Ok(bytes),
        CpmEncoding::Asn1cCompat => {
            let bit = container_count_ext_bit_offset(&asn.header, &asn.payload.management_container)?;
            Ok(remove_bit(&bytes, bit))
        }
    }
}

/// Decodes conformant UPER bytes into a [`Cpm`].
pub fn decode_cpm(bytes: &[u8]) -> Result<Cpm, V2xError> {
    let asn: pdu::CollectivePerceptionMessage =
        rasn::uper::decode(bytes).map_err(|e| V2xError::Decode(format!("CPM: {e}")))?;
    from_asn(&asn)
}

/// (Fuzz seeds, benchmarks and tests use it; it fills in every optional part we send.)
/// An example: a road-side unit's CPM with two sensors and `n_objects` objects of varied classes.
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
            SensorDescription {
                sensor_id: 1,
                sensor_type: SENSOR_TYPE_MONOVIDEO,
                range_m: 120.0,
                opening_start_deg: 10.0,
                opening_end_deg: 50.0,
                confidence_pct: 90,
            },
            SensorDescription {
                sensor_id: 2,
                sensor_type: SENSOR_TYPE_MONOVIDEO,
                range_m: 110.0,
                opening_start_deg: 190.0,
                opening_end_deg: 230.0,
                confidence_pct: 90,
            },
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
                velocity_direction_confidence_deg: if i % 4 == 1 { f64::NAN } else { 5.0 },
                age_ms: 200 * i as u32,
                class: [
                    ObjectClassKind::PASSENGER_CAR,
                    ObjectClassKind::BUS,
                    ObjectClassKind::HEAVY_TRUCK,
                    ObjectClassKind::MOTORCYCLE,
                    ObjectClassKind::PEDESTRIAN,
                    ObjectClassKind::BICYCLIST,
                ][i % 6],
                class_confidence_pct: 80,
                sensor_ids: vec![1 + (i % 2) as u8],
                dimensions: (i % 2 == 0).then_some(ObjectDimensions {
                    length_m: 4.5,
                    width_m: 1.8,
                    length_confidence_m: 0.8,
                    width_confidence_m: 0.2,
                }),
                heading_deg: (i % 2 == 0).then_some(180.0),
            })
            .collect(),
        total_objects: n_objects as u8,
        segment: None,
        originating_rsu: true,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_road_class_has_its_cdd_class_and_back() {
        for c in RoadClass::ALL {
            assert_eq!(ObjectClassKind::of(c).road_class(), Some(c), "{c}");
        }
        assert_eq!(ObjectClassKind::of(RoadClass::Van), ObjectClassKind::Vehicle(7));
        assert_eq!(ObjectClassKind::of(RoadClass::Truck), ObjectClassKind::Vehicle(8));
        assert_eq!(ObjectClassKind::Vehicle(0).road_class(), None);
    }
    use crate::units;

    #[test]
    fn round_trip_two_sensors_thirty_objects() {
        let cpm = sample_cpm(30);
        let bytes = encode_cpm(&cpm, CpmEncoding::Conformant).unwrap();
        let back = decode_cpm(&bytes).unwrap();
        assert_eq!(back.station_id, 4242);
        assert_eq!(back.reference_time, cpm.reference_time);
        assert_eq!(back.sensors.len(), 2);
        assert_eq!(back.objects.len(), 30);
        for (a, b) in cpm.objects.iter().zip(&back.objects) {
            assert_eq!(a.object_id, b.object_id);
            assert!((a.x_m - b.x_m).abs() < 0.006 && (a.y_m - b.y_m).abs() < 0.006);
            assert_eq!(a.class, b.class);
            assert_eq!(a.age_ms.min(OBJECT_AGE_CAP_MS), b.age_ms, "objectAge is capped at 1500 (CDD V2.2.1)");
            match (a.velocity_mps, b.velocity_mps) {
                // Polar on the air: the speed to 0.01 m/s, the direction to 0.1°.
                (Some((ax, ay)), Some((bx, by))) => {
                    assert!((ax.hypot(ay) - bx.hypot(by)).abs() < 0.006);
                    let turn = (units::cartesian_from_vector(ax, ay) - units::cartesian_from_vector(bx, by) + 540.0)
                        .rem_euclid(360.0)
                        - 180.0;
                    assert!(turn.abs() < 0.06, "{turn}");
                    assert_eq!(b.velocity_confidence_mps, 0.5);
                    assert_eq!(
                        a.velocity_direction_confidence_deg.is_nan(),
                        b.velocity_direction_confidence_deg.is_nan()
                    );
                    if a.velocity_direction_confidence_deg.is_finite() {
                        assert_eq!(b.velocity_direction_confidence_deg, 5.0);
                    }
                }
                (None, None) => {}
                other => panic!("velocity mismatch {other:?}"),
            }
        }
    }

    #[test]
    fn velocity_confidences_are_never_tighter_than_sent() {
        // A direction beyond 12.5° is out of range (+∞), a speed beyond 1.25 m/s too; a
        // standstill carries no direction at all.
        let mut cpm = sample_cpm(3);
        cpm.objects[1].velocity_confidence_mps = 3.0;
        cpm.objects[1].velocity_direction_confidence_deg = 20.0;
        cpm.objects[2].velocity_mps = Some((0.0, 0.0));
        let back = decode_cpm(&encode_cpm(&cpm, CpmEncoding::Conformant).unwrap()).unwrap();
        assert_eq!(
            (back.objects[1].velocity_confidence_mps, back.objects[1].velocity_direction_confidence_deg),
            (f64::INFINITY, f64::INFINITY)
        );
        assert_eq!(back.objects[2].velocity_mps, Some((0.0, 0.0)));
        assert!(back.objects[2].velocity_direction_confidence_deg.is_nan());
    }

    #[test]
    fn a_speed_below_the_speed_value_unit_goes_out_as_a_standstill() {
        // 4 mm/s is speedValue 0: its direction is the sign of the filter's noise (seen in CI:
        // a stopped car sent "0.00 m/s heading East" while its record said West), so none.
        let mut cpm = sample_cpm(2);
        cpm.objects[0].velocity_mps = Some((-0.004, 0.0));
        cpm.objects[1].velocity_mps = Some((-0.006, 0.0));
        cpm.objects[1].velocity_direction_confidence_deg = 5.0;
        let back = decode_cpm(&encode_cpm(&cpm, CpmEncoding::Conformant).unwrap()).unwrap();
        assert_eq!(back.objects[0].velocity_mps, Some((0.0, 0.0)));
        assert!(back.objects[0].velocity_direction_confidence_deg.is_nan());
        let (vx, vy) = back.objects[1].velocity_mps.unwrap();
        assert!((vx + 0.01).abs() < 1e-9 && vy.abs() < 1e-9, "{vx} {vy}");
        assert!(back.objects[1].velocity_direction_confidence_deg.is_finite());
    }

    #[test]
    fn empty_road_still_encodes_one_container() {
        let mut cpm = sample_cpm(0);
        cpm.sensors.clear();
        let back = decode_cpm(&encode_cpm(&cpm, CpmEncoding::Conformant).unwrap()).unwrap();
        assert!(back.objects.is_empty());
    }

    #[test]
    fn vehicle_subclass_rule_is_enforced() {
        let mut cpm = sample_cpm(1);
        cpm.objects[0].class = ObjectClassKind::Vehicle(4); // motorcycle(4) is not allowed here
        let err = encode_cpm(&cpm, CpmEncoding::Conformant).unwrap_err().to_string();
        assert!(err.contains("vehicleSubClass 4"), "{err}");
        for ok in VEHICLE_SUBCLASSES_ALLOWED {
            cpm.objects[0].class = ObjectClassKind::Vehicle(ok);
            encode_cpm(&cpm, CpmEncoding::Conformant).unwrap();
        }
    }
}
