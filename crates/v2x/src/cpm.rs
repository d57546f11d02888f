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

use c_its_parser::standards::cdd_2_2_1::etsi_its_cdd as cdd;
use c_its_parser::standards::cpm_2_1_1::cpm_pdu_descriptions as pdu;
use c_its_parser::standards::cpm_2_1_1::cpm_perceived_object_container as poc;
use c_its_parser::standards::cpm_2_1_1::cpm_sensor_information_container as sic;
use rasn::types::Any;
use serde::Serialize;

use crate::position::{geo_from_v2, reference_position_v2};
use crate::units::{self, TimestampIts};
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

    /// Maps a COCO class id (as the detector reports it) to the CPM object class, or `None` for a
    /// class the CPM has no place for. Motorcycles are VRUs in release 2 (`vehicleSubClass`
    /// excludes TrafficParticipantType motorcycle(4)), so they go to `vruSubClass.motorcyclist`.
    pub fn from_coco(class_id: u32) -> Option<Self> {
        match class_id {
            0 => Some(Self::PEDESTRIAN),
            1 => Some(Self::BICYCLIST),
            2 => Some(Self::PASSENGER_CAR),
            3 => Some(Self::MOTORCYCLE),
            5 => Some(Self::BUS),
            7 => Some(Self::HEAVY_TRUCK),
            _ => None,
        }
    }
}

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
    /// Velocity East/North (m/s), with its confidence; `None` until speed is known.
    pub velocity_mps: Option<(f64, f64)>,
    /// 95 % confidence of each velocity component (m/s); NaN = unavailable.
    pub velocity_confidence_mps: f64,
    /// Time since the object was first seen (ms, capped at 2047 by the CDD).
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

/// How a CPM was accepted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum CpmDialect {
    Conformant,
    Asn1cCompat,
}

/// Decodes a CPM; when the conformant decode fails, retries with the container-count extension
/// bit inserted (the asn1c dialect) and reports which dialect matched.
pub fn decode_cpm_tolerant(bytes: &[u8]) -> Result<(Cpm, CpmDialect), V2xError> {
    let first = match decode_cpm(bytes) {
        Ok(c) => return Ok((c, CpmDialect::Conformant)),
        Err(e) => e,
    };
    // The header and management container precede the bit and are the same in both dialects.
    let prefix: CpmPrefix = rasn::uper::decode(bytes).map_err(|_| first.clone())?;
    let bit = container_count_ext_bit_offset(&prefix.header, &prefix.payload.management_container)
        .map_err(|_| first.clone())?;
    let patched = insert_zero_bit(bytes, bit);
    match decode_cpm(&patched) {
        Ok(c) => Ok((c, CpmDialect::Asn1cCompat)),
        Err(_) => Err(first),
    }
}

/// The part of a CPM before its container list: enough to locate the extension bit.
/// Declared with rasn's derive, in ASN.1 terms: `SEQUENCE { header, payload SEQUENCE {
/// managementContainer, ... } }`, i.e. CPM-PDU-Descriptions cut before `cpmContainers`.
mod prefix {
    use super::{cdd, pdu};
    use rasn::prelude::*;

    #[derive(AsnType, Decode, Encode, Debug, Clone, PartialEq)]
    #[rasn(automatic_tags)]
    pub(super) struct CpmPrefix {
        pub(super) header: cdd::ItsPduHeader,
        pub(super) payload: CpmPayloadPrefix,
    }
    #[derive(AsnType, Decode, Encode, Debug, Clone, PartialEq)]
    #[rasn(automatic_tags)]
    #[non_exhaustive]
    pub(super) struct CpmPayloadPrefix {
        #[rasn(identifier = "managementContainer")]
        pub(super) management_container: pdu::ManagementContainer,
    }
}
use prefix::CpmPrefix;

/// Bit offset of the `SIZE(1..8,...)` extension bit of the container list, found with the codec
/// itself: two encodings with one and with two containers differ first in the last bit of the
/// 3-bit count, which follows the extension bit.
fn container_count_ext_bit_offset(
    header: &cdd::ItsPduHeader,
    mc: &pdu::ManagementContainer,
) -> Result<usize, V2xError> {
    let probe = |n: usize| -> Result<Vec<u8>, V2xError> {
        let c = pdu::WrappedCpmContainer::new(pdu::SENSOR_INFORMATION_CONTAINER, Any::new(vec![0]));
        let cpm = pdu::CollectivePerceptionMessage::new(
            header.clone(),
            pdu::CpmPayload::new(
                mc.clone(),
                pdu::ConstraintWrappedCpmContainers(pdu::WrappedCpmContainers(vec![c; n])),
            ),
        );
        rasn::uper::encode(&cpm).map_err(|e| V2xError::Encode(format!("CPM probe: {e}")))
    };
    let (a, b) = (probe(1)?, probe(2)?);
    let first_diff = (0..a.len().min(b.len()) * 8)
        .find(|&i| get_bit(&a, i) != get_bit(&b, i))
        .ok_or_else(|| V2xError::Encode("CPM probe encodings do not differ".into()))?;
    first_diff
        .checked_sub(3)
        .ok_or_else(|| V2xError::Encode("CPM probe: count bit too early".into()))
}

fn get_bit(bytes: &[u8], i: usize) -> bool {
    bytes.get(i / 8).is_some_and(|b| b & (0x80 >> (i % 8)) != 0)
}

/// Removes bit `at` (MSB-first), shifting the rest left; the result is padded with zero bits.
pub(crate) fn remove_bit(bytes: &[u8], at: usize) -> Vec<u8> {
    let total = bytes.len() * 8;
    let mut out = vec![0u8; bytes.len()];
    let mut j = 0;
    for i in 0..total {
        if i == at {
            continue;
        }
        if get_bit(bytes, i) {
            out[j / 8] |= 0x80 >> (j % 8);
        }
        j += 1;
    }
    out
}

/// Inserts a zero bit at `at` (MSB-first), shifting the rest right; grows by one byte.
pub(crate) fn insert_zero_bit(bytes: &[u8], at: usize) -> Vec<u8> {
    let total = bytes.len() * 8;
    let mut out = vec![0u8; bytes.len() + 1];
    let mut j = 0;
    for i in 0..total {
        if i == at {
            j += 1;
        }
        if get_bit(bytes, i) {
            out[j / 8] |= 0x80 >> (j % 8);
        }
        j += 1;
    }
    out
}

fn enc<T: rasn::Encode>(what: &str, v: &T) -> Result<Any, V2xError> {
    rasn::uper::encode(v)
        .map(Any::new)
        .map_err(|e| V2xError::Encode(format!("CPM {what}: {e}")))
}

fn coordinate(m: f64, conf_m: f64) -> cdd::CartesianCoordinateWithConfidence {
    cdd::CartesianCoordinateWithConfidence::new(
        cdd::CartesianCoordinateLarge(units::metres_to_cm(m, -131_072, 131_071)),
        // 1..4094 cm; 4095 = out of range; 4096 = unavailable.
        cdd::CoordinateConfidence(units::confidence_to_etsi(conf_m, 0.01, 4094, 4095, 4096)),
    )
}

fn dimension(m: f64, conf_m: f64) -> cdd::ObjectDimension {
    // Value 0.1 m, 1..255 (255 = out of range, 256 = unavailable); confidence 0.1 m,
    // 1..30 (31 = out of range, 32 = unavailable).
    let value = if m.is_finite() && m > 0.0 { ((m * 10.0).round() as u16).clamp(1, 255) } else { 256 };
    cdd::ObjectDimension::new(cdd::ObjectDimensionValue(value), cdd::ObjectDimensionConfidence(units::confidence_to_etsi(conf_m, 0.1, 30, 31, 32) as u8))
}

fn confidence_level(pct: u8) -> cdd::ConfidenceLevel {
    cdd::ConfidenceLevel(pct.clamp(1, 100))
}

fn object_class_asn(kind: ObjectClassKind, field: &str) -> Result<cdd::ObjectClass, V2xError> {
    Ok(match kind {
        ObjectClassKind::Vehicle(t) => {
            if !VEHICLE_SUBCLASSES_ALLOWED.contains(&t) {
                return Err(V2xError::Invalid(format!(
                    "{field}: vehicleSubClass {t} is not one of {{0, 5..11, 14}} (CDD V2.2.1 ObjectClass)"
                )));
            }
            cdd::ObjectClass::vehicleSubClass(cdd::TrafficParticipantType(t))
        }
        ObjectClassKind::Pedestrian(s) => cdd::ObjectClass::vruSubClass(cdd::VruProfileAndSubprofile::pedestrian(
            cdd::VruSubProfilePedestrian(s.min(15)),
        )),
        ObjectClassKind::Bicyclist(s) => cdd::ObjectClass::vruSubClass(
            cdd::VruProfileAndSubprofile::bicyclistAndLightVruVehicle(cdd::VruSubProfileBicyclist(s.min(15))),
        ),
        ObjectClassKind::Motorcyclist(s) => cdd::ObjectClass::vruSubClass(cdd::VruProfileAndSubprofile::motorcyclist(
            cdd::VruSubProfileMotorcyclist(s.min(15)),
        )),
        ObjectClassKind::Other => {
            return Err(V2xError::Invalid(format!("{field}: class 'other' cannot be sent")));
        }
    })
}

/// One perceived object (CDD V2.2.1 PerceivedObject); `field` names it in errors.
fn perceived_object_asn(o: &PerceivedObjectReport, field: &str) -> Result<cdd::PerceivedObject, V2xError> {
    let velocity = o.velocity_mps.map(|(vx, vy)| {
        // 0.01 m/s, 1..125; 126 = out of range (> 1.25 m/s); 127 = unavailable.
        let conf = cdd::SpeedConfidence(units::confidence_to_etsi(o.velocity_confidence_mps, 0.01, 125, 126, 127) as u8);
        cdd::Velocity3dWithConfidence::cartesianVelocity(cdd::VelocityCartesian::new(
            cdd::VelocityComponent::new(cdd::VelocityComponentValue(units::velocity_component_to_etsi(vx)), conf.clone()),
            cdd::VelocityComponent::new(cdd::VelocityComponentValue(units::velocity_component_to_etsi(vy)), conf),
            None,
        ))
    });
    let class = cdd::ObjectClassWithConfidence::new(
        object_class_asn(o.class, field)?,
        confidence_level(o.class_confidence_pct),
    );
    let sensor_ids = (!o.sensor_ids.is_empty())
        .then(|| cdd::SequenceOfIdentifier1B(o.sensor_ids.iter().map(|&s| cdd::Identifier1B(s)).collect()));
    Ok(cdd::PerceivedObject::new(
        Some(cdd::Identifier2B(o.object_id)),
        cdd::DeltaTimeMilliSecondSigned(o.measurement_delta_ms.clamp(-2048, 2047) as i16),
        cdd::CartesianPosition3dWithConfidence::new(
            coordinate(o.x_m, o.position_confidence_m),
            coordinate(o.y_m, o.position_confidence_m),
            None,
        ),
        velocity,
        None,
        o.heading_deg.map(|h| {
            cdd::EulerAnglesWithConfidence::new(
                cdd::CartesianAngle::new(
                    cdd::CartesianAngleValue(units::cartesian_angle_to_etsi(h)),
                    cdd::AngleConfidence(units::confidence_to_etsi(LANE_HEADING_CONFIDENCE_DEG, 0.1, 125, 126, 127) as u8),
                ),
                None,
                None,
            )
        }),
        None,
        None,
        None,
        o.dimensions.map(|d| dimension(d.width_m, d.width_confidence_m)),
        o.dimensions.map(|d| dimension(d.length_m, d.length_confidence_m)),
        Some(cdd::DeltaTimeMilliSecondSigned(o.age_ms.min(2047) as i16)),
        None,
        sensor_ids,
        Some(cdd::ObjectClassDescription(vec![class])),
        None,
    ))
}

/// One sensor's description (TS 103 324 SensorInformation): a radial shape of its range and
/// opening angles.
fn sensor_information_asn(s: &SensorDescription) -> sic::SensorInformation {
    let shape = cdd::Shape::radial(cdd::RadialShape::new(
        None,
        cdd::StandardLength12b((s.range_m * 10.0).round().clamp(0.0, 4095.0) as u16),
        cdd::CartesianAngleValue(units::cartesian_angle_to_etsi(s.opening_start_deg)),
        cdd::CartesianAngleValue(units::cartesian_angle_to_etsi(s.opening_end_deg)),
        None,
        None,
    ));
    sic::SensorInformation::new(cdd::Identifier1B(s.sensor_id), cdd::SensorType(s.sensor_type), Some(shape), Some(confidence_level(s.confidence_pct)), true)
}

fn to_asn(cpm: &Cpm) -> Result<pdu::CollectivePerceptionMessage, V2xError> {
    let header = cdd::ItsPduHeader::new(
        cdd::OrdinalNumber1B(PROTOCOL_VERSION_CPM),
        cdd::MessageId(MESSAGE_ID_CPM),
        cdd::StationId(cpm.station_id),
    );
    let segmentation = match cpm.segment {
        Some((this, total)) => {
            if !(1..=8).contains(&total) || !(1..=total).contains(&this) {
                return Err(V2xError::Invalid(format!("segment: {this} of {total} is outside 1..8")));
            }
            Some(cdd::MessageSegmentationInfo::new(cdd::CardinalNumber3b(total), cdd::OrdinalNumber3b(this)))
        }
        None => None,
    };
    let management = pdu::ManagementContainer::new(
        cdd::TimestampIts(cpm.reference_time.0),
        reference_position_v2(&cpm.reference_position),
        segmentation,
        None,
    );

    let mut containers = Vec::with_capacity(3);
    if cpm.originating_rsu {
        // No MAPEM reference: the pole's objects are positioned in the CPM's own frame.
        containers.push(pdu::WrappedCpmContainer::new(
            pdu::ORIGINATING_RSU_CONTAINER,
            enc("originating RSU container", &c_its_parser::standards::cpm_2_1_1::cpm_originating_station_containers::OriginatingRsuContainer::new(None))?,
        ));
    }
    if !cpm.sensors.is_empty() {
        if cpm.sensors.len() > 128 {
            return Err(V2xError::Invalid(format!("sensors: {} entries, at most 128", cpm.sensors.len())));
        }
        let list = cpm.sensors.iter().map(sensor_information_asn).collect();
        containers.push(pdu::WrappedCpmContainer::new(
            pdu::SENSOR_INFORMATION_CONTAINER,
            enc("sensor information container", &sic::SensorInformationContainer(list))?,
        ));
    }
    if !cpm.objects.is_empty() {
        if cpm.objects.len() > 255 {
            return Err(V2xError::Invalid(format!("objects: {} entries, at most 255", cpm.objects.len())));
        }
        let mut objects = Vec::with_capacity(cpm.objects.len());
        for (i, o) in cpm.objects.iter().enumerate() {
            objects.push(perceived_object_asn(o, &format!("objects[{i}] (objectId {})", o.object_id))?);
        }
        let container = poc::PerceivedObjectContainer::new(
            cdd::CardinalNumber1B(cpm.total_objects.max(cpm.objects.len().min(255) as u8)),
            poc::PerceivedObjects(objects),
        );
        containers.push(pdu::WrappedCpmContainer::new(
            pdu::PERCEIVED_OBJECT_CONTAINER,
            enc("perceived object container", &container)?,
        ));
    }
    if containers.is_empty() {
        // SIZE(1..8): a CPM must carry at least one container. An empty perceived object
        // container says "I looked and saw nothing", which is what an idle road is.
        containers.push(pdu::WrappedCpmContainer::new(
            pdu::PERCEIVED_OBJECT_CONTAINER,
            enc(
                "perceived object container",
                &poc::PerceivedObjectContainer::new(cdd::CardinalNumber1B(0), poc::PerceivedObjects(vec![])),
            )?,
        ));
    }
    Ok(pdu::CollectivePerceptionMessage::new(
        header,
        pdu::CpmPayload::new(
            management,
            pdu::ConstraintWrappedCpmContainers(pdu::WrappedCpmContainers(containers)),
        ),
    ))
}

fn from_asn(asn: &pdu::CollectivePerceptionMessage) -> Result<Cpm, V2xError> {
    if asn.header.message_id.0 != MESSAGE_ID_CPM {
        return Err(V2xError::Invalid(format!("header.messageId {} is not a CPM (14)", asn.header.message_id.0)));
    }
    let mc = &asn.payload.management_container;
    let mut cpm = Cpm {
        station_id: asn.header.station_id.0,
        reference_time: TimestampIts(mc.reference_time.0),
        reference_position: geo_from_v2(&mc.reference_position),
        sensors: Vec::new(),
        objects: Vec::new(),
        total_objects: 0,
        segment: mc.segmentation_info.as_ref().map(|s| (s.this_msg_no.0, s.total_msg_no.0)),
        originating_rsu: false,
    };
    for (ci, c) in asn.payload.cpm_containers.0 .0.iter().enumerate() {
        let data = c.container_data.as_bytes();
        match c.container_id.0 {
            id if id == pdu::SENSOR_INFORMATION_CONTAINER.0 => {
                let list: sic::SensorInformationContainer = rasn::uper::decode(data)
                    .map_err(|e| V2xError::Decode(format!("cpmContainers[{ci}] sensorInformationContainer: {e}")))?;
                for s in list.0 {
                    let (range_m, start, end) = match &s.perception_region_shape {
                        Some(cdd::Shape::radial(r)) => (
                            r.range.0 as f64 / 10.0,
                            r.horizontal_opening_angle_start.0 as f64 / 10.0,
                            r.horizontal_opening_angle_end.0 as f64 / 10.0,
                        ),
                        _ => (f64::NAN, f64::NAN, f64::NAN),
                    };
                    cpm.sensors.push(SensorDescription {
                        sensor_id: s.sensor_id.0,
                        sensor_type: s.sensor_type.0,
                        range_m,
                        opening_start_deg: start,
                        opening_end_deg: end,
                        confidence_pct: s.perception_region_confidence.map_or(101, |c| c.0),
                    });
                }
            }
            id if id == pdu::PERCEIVED_OBJECT_CONTAINER.0 => {
                let poc: poc::PerceivedObjectContainer = rasn::uper::decode(data)
                    .map_err(|e| V2xError::Decode(format!("cpmContainers[{ci}] perceivedObjectContainer: {e}")))?;
                cpm.total_objects = poc.number_of_perceived_objects.0;
                for (oi, o) in poc.perceived_objects.0.iter().enumerate() {
                    cpm.objects.push(object_from_asn(o, &format!("perceivedObjects[{oi}]"))?);
                }
            }
            id if id == pdu::ORIGINATING_RSU_CONTAINER.0 => cpm.originating_rsu = true,
            _ => {} // Containers this station does not interpret (originating vehicle, regions).
        }
    }
    Ok(cpm)
}

fn object_from_asn(o: &cdd::PerceivedObject, field: &str) -> Result<PerceivedObjectReport, V2xError> {
    let object_id = o
        .object_id
        .as_ref()
        .ok_or_else(|| V2xError::Invalid(format!("{field}.objectId is absent (TS 103 324 V2.1.1 requires it)")))?
        .0;
    let (class, class_confidence_pct) = match o.classification.as_ref().and_then(|c| c.0.first()) {
        Some(c) => {
            let kind = match &c.object_class {
                cdd::ObjectClass::vehicleSubClass(t) => {
                    if !VEHICLE_SUBCLASSES_ALLOWED.contains(&t.0) {
                        return Err(V2xError::Invalid(format!(
                            "{field}.classification.vehicleSubClass {} is not one of {{0, 5..11, 14}}",
                            t.0
                        )));
                    }
                    ObjectClassKind::Vehicle(t.0)
                }
                cdd::ObjectClass::vruSubClass(cdd::VruProfileAndSubprofile::pedestrian(s)) => ObjectClassKind::Pedestrian(s.0),
                cdd::ObjectClass::vruSubClass(cdd::VruProfileAndSubprofile::bicyclistAndLightVruVehicle(s)) => {
                    ObjectClassKind::Bicyclist(s.0)
                }
                cdd::ObjectClass::vruSubClass(cdd::VruProfileAndSubprofile::motorcyclist(s)) => ObjectClassKind::Motorcyclist(s.0),
                _ => ObjectClassKind::Other,
            };
            (kind, c.confidence.0)
        }
        None => (ObjectClassKind::Other, 101),
    };
    let (velocity_mps, velocity_confidence_mps) = match &o.velocity {
        Some(cdd::Velocity3dWithConfidence::cartesianVelocity(v)) => (
            Some((v.x_velocity.value.0 as f64 / 100.0, v.y_velocity.value.0 as f64 / 100.0)),
            // 127 (unavailable) reads as NaN; 126 (out of range, "more than 1.25 m/s") as +∞.
            units::confidence_from_etsi(v.x_velocity.confidence.0 as u16, 0.01, 126, 127),
        ),
        Some(cdd::Velocity3dWithConfidence::polarVelocity(p)) => {
            let s = p.velocity_magnitude.speed_value.0 as f64 / 100.0;
            let a = (p.velocity_direction.value.0 as f64 / 10.0).to_radians();
            (Some((s * a.cos(), s * a.sin())), units::confidence_from_etsi(p.velocity_magnitude.speed_confidence.0 as u16, 0.01, 126, 127))
        }
        _ => (None, f64::NAN),
    };
    Ok(PerceivedObjectReport {
        object_id,
        measurement_delta_ms: o.measurement_delta_time.0 as i32,
        x_m: o.position.x_coordinate.value.0 as f64 / 100.0,
        y_m: o.position.y_coordinate.value.0 as f64 / 100.0,
        // CoordinateConfidence 0.01 m: 4095 = out of range, 4096 = unavailable.
        position_confidence_m: units::confidence_from_etsi(o.position.x_coordinate.confidence.0, 0.01, 4095, 4096),
        velocity_mps,
        velocity_confidence_mps,
        age_ms: o.object_age.as_ref().map_or(0, |a| a.0.max(0) as u32),
        class,
        class_confidence_pct,
        sensor_ids: o.sensor_id_list.as_ref().map_or_else(Vec::new, |l| l.0.iter().map(|s| s.0).collect()),
        dimensions: match (&o.object_dimension_x, &o.object_dimension_y) {
            (Some(x), Some(y)) => Some(ObjectDimensions {
                // ObjectDimensionValue 0.1 m (255 = out of range, 256 = unavailable); confidence
                // 0.1 m (31 = out of range, 32 = unavailable).
                length_m: units::confidence_from_etsi(x.value.0, 0.1, 255, 256),
                width_m: units::confidence_from_etsi(y.value.0, 0.1, 255, 256),
                length_confidence_m: units::confidence_from_etsi(x.confidence.0 as u16, 0.1, 31, 32),
                width_confidence_m: units::confidence_from_etsi(y.confidence.0 as u16, 0.1, 31, 32),
            }),
            _ => None,
        },
        heading_deg: o.angles.as_ref().and_then(|a| (a.z_angle.value.0 < 3600).then(|| a.z_angle.value.0 as f64 / 10.0)),
    })
}

/// Encodes one cycle's objects as one or more CPMs of at most `max_bytes` each (clause 6.1.4
/// message segmentation): objects are never dropped to fit; the sensor information container
/// travels in the first segment. Fails only if a single object cannot fit, or more than 8
/// segments would be needed.
pub fn encode_cpm_segmented(cpm: &Cpm, max_bytes: usize, encoding: CpmEncoding) -> Result<Vec<Vec<u8>>, V2xError> {
    let mut whole = cpm.clone();
    whole.total_objects = cpm.objects.len().min(255) as u8;
    whole.segment = None;
    let bytes = encode_cpm(&whole, encoding)?;
    if bytes.len() <= max_bytes {
        return Ok(vec![bytes]);
    }
    // Greedy packing: grow each segment until the next object would overflow it.
    let mut segments: Vec<(usize, usize)> = Vec::new(); // [start, end) ranges of objects
    let mut start = 0;
    while start < cpm.objects.len() {
        let mut end = start + 1;
        let fits = |s: usize, e: usize| -> Result<bool, V2xError> {
            let part = segment_message(&whole, s, e, s == 0, (1, 8));
            Ok(encode_cpm(&part, encoding)?.len() <= max_bytes)
        };
        if !fits(start, end)? {
            return Err(V2xError::Invalid(format!(
                "objects[{start}] alone does not fit in max_message_bytes = {max_bytes}"
            )));
        }
        while end < cpm.objects.len() && fits(start, end + 1)? {
            end += 1;
        }
        segments.push((start, end));
        start = end;
    }
    if segments.len() > 8 {
        return Err(V2xError::Invalid(format!(
            "{} objects need {} CPM segments of {max_bytes} bytes; the CPM allows 8",
            cpm.objects.len(),
            segments.len()
        )));
    }
    let total = segments.len() as u8;
    segments
        .iter()
        .enumerate()
        .map(|(i, &(s, e))| encode_cpm(&segment_message(&whole, s, e, i == 0, (i as u8 + 1, total)), encoding))
        .collect()
}

fn segment_message(whole: &Cpm, start: usize, end: usize, with_sensors: bool, seg: (u8, u8)) -> Cpm {
    Cpm {
        sensors: if with_sensors { whole.sensors.clone() } else { Vec::new() },
        objects: whole.objects[start..end].to_vec(),
        segment: Some(seg),
        ..whole.clone()
    }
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

#[cfg(test)]
mod tests {
    use super::*;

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
            assert_eq!(a.age_ms.min(2047), b.age_ms);
            match (a.velocity_mps, b.velocity_mps) {
                (Some((ax, ay)), Some((bx, by))) => assert!((ax - bx).abs() < 0.006 && (ay - by).abs() < 0.006),
                (None, None) => {}
                other => panic!("velocity mismatch {other:?}"),
            }
        }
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

    #[test]
    fn asn1c_dialect_differs_in_exactly_one_bit_and_is_accepted() {
        let cpm = sample_cpm(5);
        let conformant = encode_cpm(&cpm, CpmEncoding::Conformant).unwrap();
        let compat = encode_cpm(&cpm, CpmEncoding::Asn1cCompat).unwrap();
        // Same bits once the extension bit is put back.
        let asn = to_asn(&cpm).unwrap();
        let at = container_count_ext_bit_offset(&asn.header, &asn.payload.management_container).unwrap();
        assert_eq!(insert_zero_bit(&compat, at)[..conformant.len()], conformant[..]);
        // 48 header bits + payload extension bit + management container precede it.
        assert!(at > 49, "{at}");
        let (back, dialect) = decode_cpm_tolerant(&compat).unwrap();
        assert_eq!(dialect, CpmDialect::Asn1cCompat);
        assert_eq!(back.objects.len(), 5);
        let (_, dialect) = decode_cpm_tolerant(&conformant).unwrap();
        assert_eq!(dialect, CpmDialect::Conformant);
    }

    #[test]
    fn segmentation_keeps_every_object() {
        let cpm = sample_cpm(40);
        let whole = encode_cpm(&cpm, CpmEncoding::Conformant).unwrap();
        let parts = encode_cpm_segmented(&cpm, whole.len() / 3, CpmEncoding::Conformant).unwrap();
        assert!(parts.len() >= 3, "{}", parts.len());
        let mut ids = Vec::new();
        for (i, p) in parts.iter().enumerate() {
            assert!(p.len() <= whole.len() / 3);
            let d = decode_cpm(p).unwrap();
            assert_eq!(d.segment, Some((i as u8 + 1, parts.len() as u8)));
            assert_eq!(d.total_objects, 40);
            assert_eq!(d.sensors.is_empty(), i != 0);
            ids.extend(d.objects.iter().map(|o| o.object_id));
        }
        assert_eq!(ids, (100..140).collect::<Vec<u16>>());
    }

    #[test]
    fn bit_helpers_invert() {
        let b = [0b1011_0110u8, 0b0101_1100];
        for at in 0..16 {
            let removed = remove_bit(&insert_zero_bit(&b, at), at);
            assert_eq!(&removed[..2], &b);
        }
    }
}
