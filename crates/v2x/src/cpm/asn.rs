//! Our [`Cpm`] to and from the generated `c-its-parser` types (CDD V2.2.1, CPM V2.1.1), with
//! the rules the generated code does not enforce.

use c_its_parser::standards::cdd_2_2_1::etsi_its_cdd as cdd;
use c_its_parser::standards::cpm_2_1_1::cpm_pdu_descriptions as pdu;
use c_its_parser::standards::cpm_2_1_1::cpm_perceived_object_container as poc;
use c_its_parser::standards::cpm_2_1_1::cpm_sensor_information_container as sic;
use rasn::types::Any;

use super::*;
use crate::position::{geo_from_v2, reference_position_v2};
use crate::units;
use crate::V2xError;

fn enc<T: rasn::Encode>(what: &str, v: &T) -> Result<Any, V2xError> {
    rasn::uper::encode(v).map(Any::new).map_err(|e| V2xError::Encode(format!("CPM {what}: {e}")))
}

fn coordinate(m: f64, conf_m: f64) -> cdd::CartesianCoordinateWithConfidence {
    cdd::CartesianCoordinateWithConfidence::new(
        cdd::CartesianCoordinateLarge(units::metres_to_cm(m, -131_072, 131_071)),
        // 1..4094 cm; 4095 = out of range; 4096 = unavailable.
        cdd::CoordinateConfidence(units::confidence_to_etsi(conf_m, 0.01, 4094, 4095, 4096)),
    )
}

/// The wider of two confidences; unavailable (NaN) if either is (`f64::max` would drop it).
fn wider(a: f64, b: f64) -> f64 {
    if a.is_nan() || b.is_nan() {
        f64::NAN
    } else {
        a.max(b)
    }
}

fn dimension(m: f64, conf_m: f64) -> cdd::ObjectDimension {
    // Value 0.1 m, 1..255 (255 = out of range, 256 = unavailable); confidence 0.1 m,
    // 1..30 (31 = out of range, 32 = unavailable).
    let value = if m.is_finite() && m > 0.0 { ((m * 10.0).round() as u16).clamp(1, 255) } else { 256 };
    cdd::ObjectDimension::new(
        cdd::ObjectDimensionValue(value),
        cdd::ObjectDimensionConfidence(units::confidence_to_etsi(conf_m, 0.1, 30, 31, 32) as u8),
    )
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
        // Polar (CDD V2.2.1 VelocityPolarWithZ): the magnitude with SpeedConfidence (0.01 m/s,
        // 1..125; 126 = out of range, more than 1.25 m/s; 127 = unavailable) and the direction
        // with its own AngleConfidence (0.1°, 1..125; 126 = more than 12.5°; 127 = unavailable).
        // A standstill has no direction: it is sent unavailable (3601) — and a standstill is
        // what a speed that rounds to 0 at the SpeedValue's 0.01 m/s is (a receiver reads
        // speedValue 0 as at rest whatever the direction says); the angle of a sub-centimetre
        // vector is only the sign of the filter's noise.
        let speed = vx.hypot(vy);
        let direction = if units::speed_to_etsi(speed) > 0 { units::cartesian_from_vector(vx, vy) } else { f64::NAN };
        let direction_conf = if direction.is_finite() { o.velocity_direction_confidence_deg } else { f64::NAN };
        cdd::Velocity3dWithConfidence::polarVelocity(cdd::VelocityPolarWithZ::new(
            cdd::Speed::new(
                cdd::SpeedValue(units::speed_to_etsi(speed)),
                cdd::SpeedConfidence(units::confidence_to_etsi(o.velocity_confidence_mps, 0.01, 125, 126, 127) as u8),
            ),
            cdd::CartesianAngle::new(
                cdd::CartesianAngleValue(units::cartesian_angle_to_etsi(direction)),
                cdd::AngleConfidence(units::confidence_to_etsi(direction_conf, 0.1, 125, 126, 127) as u8),
            ),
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
                    cdd::AngleConfidence(
                        units::confidence_to_etsi(LANE_HEADING_CONFIDENCE_DEG, 0.1, 125, 126, 127) as u8
                    ),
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
        Some(cdd::DeltaTimeMilliSecondSigned(o.age_ms.min(super::OBJECT_AGE_CAP_MS) as i16)),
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
    sic::SensorInformation::new(
        cdd::Identifier1B(s.sensor_id),
        cdd::SensorType(s.sensor_type),
        Some(shape),
        Some(confidence_level(s.confidence_pct)),
        true,
    )
}

pub(super) fn to_asn(cpm: &Cpm) -> Result<pdu::CollectivePerceptionMessage, V2xError> {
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
            enc(
                "originating RSU container",
                &c_its_parser::standards::cpm_2_1_1::cpm_originating_station_containers::OriginatingRsuContainer::new(
                    None,
                ),
            )?,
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
        pdu::CpmPayload::new(management, pdu::ConstraintWrappedCpmContainers(pdu::WrappedCpmContainers(containers))),
    ))
}

pub(super) fn from_asn(asn: &pdu::CollectivePerceptionMessage) -> Result<Cpm, V2xError> {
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
                cdd::ObjectClass::vruSubClass(cdd::VruProfileAndSubprofile::pedestrian(s)) => {
                    ObjectClassKind::Pedestrian(s.0)
                }
                cdd::ObjectClass::vruSubClass(cdd::VruProfileAndSubprofile::bicyclistAndLightVruVehicle(s)) => {
                    ObjectClassKind::Bicyclist(s.0)
                }
                cdd::ObjectClass::vruSubClass(cdd::VruProfileAndSubprofile::motorcyclist(s)) => {
                    ObjectClassKind::Motorcyclist(s.0)
                }
                _ => ObjectClassKind::Other,
            };
            (kind, c.confidence.0)
        }
        None => (ObjectClassKind::Other, 101),
    };
    let (velocity_mps, velocity_confidence_mps, velocity_direction_confidence_deg) = match &o.velocity {
        Some(cdd::Velocity3dWithConfidence::cartesianVelocity(v)) => (
            Some((v.x_velocity.value.0 as f64 / 100.0, v.y_velocity.value.0 as f64 / 100.0)),
            // 127 (unavailable) reads as NaN; 126 (out of range, "more than 1.25 m/s") as +∞.
            // The speed is as unsure as the less sure component; a cartesian pair states no
            // direction of its own.
            wider(
                units::confidence_from_etsi(v.x_velocity.confidence.0 as u16, 0.01, 126, 127),
                units::confidence_from_etsi(v.y_velocity.confidence.0 as u16, 0.01, 126, 127),
            ),
            f64::NAN,
        ),
        Some(cdd::Velocity3dWithConfidence::polarVelocity(p)) => {
            let s = units::speed_from_etsi(p.velocity_magnitude.speed_value.0).unwrap_or(f64::NAN);
            let direction = units::heading_from_etsi(p.velocity_direction.value.0);
            let (e, n) = direction.map_or((f64::NAN, f64::NAN), |a| (a.to_radians().cos(), a.to_radians().sin()));
            let velocity = if s == 0.0 {
                Some((0.0, 0.0))
            } else {
                (s.is_finite() && direction.is_some()).then_some((s * e, s * n))
            };
            let direction_conf = if direction.is_some() {
                units::confidence_from_etsi(p.velocity_direction.confidence.0 as u16, 0.1, 126, 127)
            } else {
                f64::NAN
            };
            (
                velocity,
                units::confidence_from_etsi(p.velocity_magnitude.speed_confidence.0 as u16, 0.01, 126, 127),
                direction_conf,
            )
        }
        _ => (None, f64::NAN, f64::NAN),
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
        velocity_direction_confidence_deg,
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
        heading_deg: o
            .angles
            .as_ref()
            .and_then(|a| (a.z_angle.value.0 < 3600).then(|| a.z_angle.value.0 as f64 / 10.0)),
    })
}
