//! Cooperative Awareness Message, ETSI EN 302 637-2 V1.4.1, typed.
//!
//! The robot sends CAMs as StationType pedestrian(1) with the basic vehicle high-frequency
//! container (CAM 1.4.1 has no pedestrian container; a VAM, TS 103 300-3, would be the VRU-native
//! message). Connected cars' CAMs are decoded into the same [`Cam`].

use c_its_parser::standards::cam_1_4_1::cam_pdu_descriptions as pdu;
use c_its_parser::standards::cdd_1_3_1_1::its_container as cdd;
use serde::Serialize;

use crate::position::{geo_from_v1, reference_position_v1};
use crate::units;
use crate::{GeoPosition, V2xError};

/// ItsPduHeader.messageID of a CAM (CDD V1.3.1: cam(2)).
pub const MESSAGE_ID_CAM: u8 = 2;
/// protocolVersion of EN 302 637-2 V1.4.1.
pub const PROTOCOL_VERSION_CAM: u8 = 2;

/// CDD StationType values used here.
pub mod station_type {
    pub const UNKNOWN: u8 = 0;
    pub const PEDESTRIAN: u8 = 1;
    pub const PASSENGER_CAR: u8 = 5;
    /// CDD StationType specialVehicles: what a road-works flagger or a safety vehicle is.
    pub const SPECIAL_VEHICLES: u8 = 10;
    pub const ROAD_SIDE_UNIT: u8 = 15;
}

/// One CAM in our terms.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Cam {
    pub station_id: u32,
    pub station_type: u8,
    /// TimestampIts mod 65536 at the time the position was taken.
    pub generation_delta_time: u16,
    pub position: GeoPosition,
    /// Degrees clockwise from North; `None` = unavailable.
    pub heading_deg: Option<f64>,
    /// 95 % confidence of the heading (degrees, CDD HeadingConfidence 0.1°..12.5°); `None` =
    /// unavailable (127) — a heading whose confidence nobody stated is sent as such.
    #[serde(default)]
    pub heading_confidence_deg: Option<f64>,
    /// Ground speed (m/s); `None` = unavailable.
    pub speed_mps: Option<f64>,
    /// 95 % confidence of the speed (m/s, CDD SpeedConfidence); `None` = unavailable.
    #[serde(default)]
    pub speed_confidence_mps: Option<f64>,
    /// Vehicle length and width (m); `None` = unavailable.
    pub length_m: Option<f64>,
    pub width_m: Option<f64>,
    /// The low-frequency container with the path history (EN 302 637-2 §6.1.3: in the first
    /// CAM, then whenever 500 ms have passed since the last one); `None` = no LF container.
    #[serde(default)]
    pub path_history: Option<Vec<PathPoint>>,
}

/// A point of the path the station came along, newest first. Absolute here; the CAM carries
/// each as the offset from the one before it (the first from the reference position) and the
/// time travelled since (CDD PathPoint, TS 102 894-2).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
pub struct PathPoint {
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// Seconds before the CAM's reference position was taken; `None` = unavailable.
    pub age_s: Option<f64>,
}

/// CDD DeltaLatitude/DeltaLongitude: 0.1 µdeg within ±131071; 131072 = unavailable.
const DELTA_UNAVAILABLE: i32 = 131_072;

fn delta_0_1_microdeg(d_deg: f64) -> i32 {
    let v = (d_deg * 1e7).round();
    if v.is_finite() && v.abs() <= 131_071.0 {
        v as i32
    } else {
        DELTA_UNAVAILABLE
    }
}

fn path_history_to_asn(reference: &GeoPosition, points: &[PathPoint]) -> cdd::PathHistory {
    let mut prev = (reference.lat_deg, reference.lon_deg, 0.0f64);
    let mut out = Vec::with_capacity(points.len().min(40));
    for p in points.iter().take(40) {
        let dt = p.age_s.map(|a| ((a - prev.2) * 100.0).round().clamp(1.0, 65_535.0) as i64);
        out.push(cdd::PathPoint::new(
            cdd::DeltaReferencePosition::new(
                cdd::DeltaLatitude(delta_0_1_microdeg(p.lat_deg - prev.0)),
                cdd::DeltaLongitude(delta_0_1_microdeg(p.lon_deg - prev.1)),
                cdd::DeltaAltitude(12_800), // unavailable
            ),
            dt.map(|t| cdd::PathDeltaTime(t.into())),
        ));
        prev = (p.lat_deg, p.lon_deg, p.age_s.unwrap_or(prev.2));
    }
    cdd::PathHistory(out)
}

fn path_history_from_asn(reference: &GeoPosition, h: &cdd::PathHistory) -> Vec<PathPoint> {
    let (mut lat, mut lon, mut age) = (reference.lat_deg, reference.lon_deg, Some(0.0));
    h.0.iter()
        .map(|p| {
            let d = &p.path_position;
            lat =
                if d.delta_latitude.0 == DELTA_UNAVAILABLE { f64::NAN } else { lat + d.delta_latitude.0 as f64 * 1e-7 };
            lon = if d.delta_longitude.0 == DELTA_UNAVAILABLE {
                f64::NAN
            } else {
                lon + d.delta_longitude.0 as f64 * 1e-7
            };
            age = match (&p.path_delta_time, age) {
                (Some(t), Some(a)) => i64::try_from(&t.0).ok().map(|t| a + t as f64 / 100.0),
                _ => None,
            };
            PathPoint { lat_deg: lat, lon_deg: lon, age_s: age }
        })
        .collect()
}

/// Encodes a CAM to UPER.
pub fn encode_cam(cam: &Cam) -> Result<Vec<u8>, V2xError> {
    let heading = cdd::Heading::new(
        cdd::HeadingValue(cam.heading_deg.map_or(3_601, units::heading_to_etsi)),
        // 1..125 = 0.1°..12.5°; 126 = out of range; 127 = unavailable (TS 102 894-2).
        cdd::HeadingConfidence(match (cam.heading_deg, cam.heading_confidence_deg) {
            (None, _) | (Some(_), None) => 127,
            (Some(_), Some(c)) => ((c * 10.0).round() as i64).clamp(1, 126) as u8,
        }),
    );
    let speed = cdd::Speed::new(
        cdd::SpeedValue(cam.speed_mps.map_or(16_383, units::speed_to_etsi)),
        // 1..125 cm/s; 126 = out of range; 127 = unavailable (TS 102 894-2 SpeedConfidence).
        cdd::SpeedConfidence(match (cam.speed_mps, cam.speed_confidence_mps) {
            (None, _) | (Some(_), None) => 127,
            (Some(_), Some(c)) => ((c * 100.0).round() as i64).clamp(1, 126) as u8,
        }),
    );
    let length = cdd::VehicleLength::new(
        cdd::VehicleLengthValue(cam.length_m.map_or(1_023, |l| ((l * 10.0).round() as i64).clamp(1, 1_022) as u16)),
        cdd::VehicleLengthConfidenceIndication::unavailable,
    );
    let width = cdd::VehicleWidth(cam.width_m.map_or(62, |w| ((w * 10.0).round() as i64).clamp(1, 61) as u8));
    let hf = pdu::BasicVehicleContainerHighFrequency::new(
        heading,
        speed,
        cdd::DriveDirection::unavailable,
        length,
        width,
        cdd::LongitudinalAcceleration::new(cdd::LongitudinalAccelerationValue(161), cdd::AccelerationConfidence(102)),
        cdd::Curvature::new(cdd::CurvatureValue(1_023), cdd::CurvatureConfidence::unavailable),
        cdd::CurvatureCalculationMode::unavailable,
        cdd::YawRate::new(cdd::YawRateValue(32_767), cdd::YawRateConfidence::unavailable),
        None,
        None,
        None,
        None,
        None,
        None,
        None,
    );
    let asn = pdu::CAM::new(
        cdd::ItsPduHeader::new(PROTOCOL_VERSION_CAM, MESSAGE_ID_CAM, cdd::StationID(cam.station_id)),
        pdu::CoopAwareness::new(
            pdu::GenerationDeltaTime(cam.generation_delta_time),
            pdu::CamParameters::new(
                pdu::BasicContainer::new(cdd::StationType(cam.station_type), reference_position_v1(&cam.position)),
                pdu::HighFrequencyContainer::basicVehicleContainerHighFrequency(hf),
                cam.path_history.as_ref().map(|points| {
                    pdu::LowFrequencyContainer::basicVehicleContainerLowFrequency(
                        pdu::BasicVehicleContainerLowFrequency::new(
                            cdd::VehicleRole::default,
                            cdd::ExteriorLights(Default::default()),
                            path_history_to_asn(&cam.position, points),
                        ),
                    )
                }),
                None,
            ),
        ),
    );
    rasn::uper::encode(&asn).map_err(|e| V2xError::Encode(format!("CAM: {e}")))
}

/// Decodes a CAM from UPER.
pub fn decode_cam(bytes: &[u8]) -> Result<Cam, V2xError> {
    let asn: pdu::CAM = rasn::uper::decode(bytes).map_err(|e| V2xError::Decode(format!("CAM: {e}")))?;
    if asn.header.message_id != MESSAGE_ID_CAM {
        return Err(V2xError::Invalid(format!("header.messageID {} is not a CAM (2)", asn.header.message_id)));
    }
    let p = &asn.cam.cam_parameters;
    let (heading_deg, heading_confidence_deg, speed_mps, speed_confidence_mps, length_m, width_m) =
        match &p.high_frequency_container {
            pdu::HighFrequencyContainer::basicVehicleContainerHighFrequency(hf) => (
                units::heading_from_etsi(hf.heading.heading_value.0),
                (hf.heading.heading_confidence.0 < 127)
                    .then(|| units::confidence_from_etsi(hf.heading.heading_confidence.0 as u16, 0.1, 126, 127)),
                units::speed_from_etsi(hf.speed.speed_value.0),
                // outOfRange (126) is "more than 1.25 m/s": unbounded (+∞), never its lower bound.
                (hf.speed.speed_confidence.0 < 127)
                    .then(|| units::confidence_from_etsi(hf.speed.speed_confidence.0 as u16, 0.01, 126, 127)),
                (hf.vehicle_length.vehicle_length_value.0 != 1_023)
                    .then(|| hf.vehicle_length.vehicle_length_value.0 as f64 / 10.0),
                (hf.vehicle_width.0 != 62).then(|| hf.vehicle_width.0 as f64 / 10.0),
            ),
            _ => (None, None, None, None, None, None),
        };
    let position = geo_from_v1(&p.basic_container.reference_position);
    // (The container is extensible: a later alternative carries no path history we know of.)
    let path_history = p.low_frequency_container.as_ref().map(|lf| match lf {
        pdu::LowFrequencyContainer::basicVehicleContainerLowFrequency(b) => {
            path_history_from_asn(&position, &b.path_history)
        }
        #[allow(unreachable_patterns)]
        _ => Vec::new(),
    });
    Ok(Cam {
        station_id: asn.header.station_id.0,
        station_type: p.basic_container.station_type.0,
        generation_delta_time: asn.cam.generation_delta_time.0,
        position,
        path_history,
        heading_deg,
        heading_confidence_deg,
        speed_mps,
        speed_confidence_mps,
        length_m,
        width_m,
    })
}

/// (Fuzz seeds, benchmarks and tests use it; it fills in every optional part we send.)
/// An example: a passenger car's CAM with heading, speed and size.
pub fn sample_cam() -> Cam {
    Cam {
        station_id: 77,
        station_type: station_type::PASSENGER_CAR,
        generation_delta_time: 4321,
        position: GeoPosition::new(52.266_36, 10.515_71),
        heading_deg: Some(271.3),
        heading_confidence_deg: Some(1.0),
        speed_mps: Some(9.35),
        speed_confidence_mps: Some(0.1),
        length_m: Some(4.6),
        width_m: Some(1.8),
        path_history: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unavailable_confidences_decode_as_null_never_as_a_number() {
        // Vanetza sends SemiAxisLength 4095 (unavailable); it once printed as 40.95 m.
        let mut cam = sample_cam();
        (cam.position.semi_major_m, cam.position.semi_minor_m, cam.speed_confidence_mps) = (f64::NAN, 50.0, None);
        let bytes = encode_cam(&cam).unwrap();
        let back = decode_cam(&bytes).unwrap();
        assert!(back.position.semi_major_m.is_nan(), "4095 = unavailable");
        assert_eq!(back.position.semi_minor_m, f64::INFINITY, "4094 = out of range: unbounded, never its bound");
        let json = serde_json::to_value(&back).unwrap();
        assert!(json["position"]["semi_major_m"].is_null(), "{json}");
        assert!(json["speed_confidence_mps"].is_null(), "{json}");
    }

    #[test]
    fn round_trip_vehicle_and_robot() {
        let cam = sample_cam();
        let back = decode_cam(&encode_cam(&cam).unwrap()).unwrap();
        assert_eq!(back.station_id, 77);
        assert_eq!(back.generation_delta_time, 4321);
        assert!((back.position.lat_deg - 52.266_36).abs() < 1e-7);
        assert_eq!(back.heading_deg, Some(271.3));
        assert_eq!(back.speed_mps, Some(9.35));
        assert_eq!(back.length_m, Some(4.6));

        let robot = Cam {
            station_type: station_type::PEDESTRIAN,
            heading_deg: None,
            speed_mps: Some(0.0),
            length_m: None,
            width_m: None,
            ..cam
        };
        let back = decode_cam(&encode_cam(&robot).unwrap()).unwrap();
        assert_eq!(back.station_type, 1);
        assert_eq!(back.heading_deg, None);
        assert_eq!(back.length_m, None);
        assert_eq!(back.path_history, None, "no LF container unless asked");
    }

    #[test]
    fn low_frequency_container_carries_the_path_history_as_deltas() {
        let path = vec![
            PathPoint { lat_deg: 52.266_35, lon_deg: 10.515_70, age_s: Some(0.5) },
            PathPoint { lat_deg: 52.266_33, lon_deg: 10.515_68, age_s: Some(1.2) },
            PathPoint { lat_deg: 52.266_30, lon_deg: 10.515_65, age_s: None },
        ];
        let cam = Cam { path_history: Some(path.clone()), ..sample_cam() };
        let bytes = encode_cam(&cam).unwrap();
        let back = decode_cam(&bytes).unwrap().path_history.unwrap();
        assert_eq!(back.len(), 3);
        for (a, b) in back.iter().zip(&path) {
            assert!((a.lat_deg - b.lat_deg).abs() < 2e-7 && (a.lon_deg - b.lon_deg).abs() < 2e-7, "{a:?} vs {b:?}");
        }
        assert_eq!((back[0].age_s, back[1].age_s, back[2].age_s), (Some(0.5), Some(1.2), None));
        // An empty history is still a LF container.
        let empty = Cam { path_history: Some(vec![]), ..sample_cam() };
        assert_eq!(decode_cam(&encode_cam(&empty).unwrap()).unwrap().path_history, Some(vec![]));
        assert!(encode_cam(&empty).unwrap().len() > encode_cam(&sample_cam()).unwrap().len());
    }
}
