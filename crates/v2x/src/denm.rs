//! Decentralized Environmental Notification Message: EN 302 637-3 V1.3.1 (v1) and
//! TS 103 831 V2.2.1 (v2), typed.
//!
//! [`Denm`] carries the management container fields a repeater needs (actionId, detection and
//! reference time, termination, validity duration, transmission interval) and the event type.
//! The v2 presence rule of TS 103 831 `DenmPayload` is enforced in both directions: without
//! termination the situation and location containers are present; with termination the
//! situation, location and à-la-carte containers are absent.

use c_its_parser::standards::cdd_1_3_1_1::its_container as cdd1;
use c_its_parser::standards::cdd_2_2_1::etsi_its_cdd as cdd2;
use c_its_parser::standards::denm_1_3_1::denm_pdu_descriptions as v1;
use c_its_parser::standards::denm_2_2_1::denm_pdu_description as v2;
use serde::Serialize;

use crate::units::TimestampIts;
use crate::{GeoPosition, V2xError};

/// ItsPduHeader messageID of a DENM (CDD: denm(1)).
pub const MESSAGE_ID_DENM: u8 = 1;
/// Default validityDuration (EN 302 637-3 §8.1 / ASN.1 DEFAULT defaultValidity = 600 s).
pub const DEFAULT_VALIDITY_S: u32 = 600;
/// CauseCodeType roadworks(3).
pub const CAUSE_ROADWORKS: u8 = 3;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DenmVersion {
    /// EN 302 637-3 V1.3.1, protocolVersion 1.
    V1,
    /// TS 103 831 V2.2.1, protocolVersion 2.
    V2,
}

impl DenmVersion {
    pub fn protocol_version(self) -> u8 {
        match self {
            Self::V1 => 1,
            Self::V2 => 2,
        }
    }
}

/// ActionID: the identity of a DENM event (originating station + sequence number).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
pub struct ActionId {
    pub originating_station_id: u32,
    pub sequence_number: u16,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Termination {
    Cancellation,
    Negation,
}

/// One DENM in our terms.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Denm {
    pub version: DenmVersion,
    /// Station that sent this copy (header); differs from the originator when repeated.
    pub station_id: u32,
    pub action_id: ActionId,
    pub detection_time: TimestampIts,
    pub reference_time: TimestampIts,
    pub termination: Option<Termination>,
    pub event_position: GeoPosition,
    pub validity_duration_s: u32,
    /// Keep-alive forwarding interval (ms, 1..10000); `None` = no repetition requested.
    pub transmission_interval_ms: Option<u16>,
    pub station_type: u8,
    /// (causeCode, subCauseCode) of the situation container; `None` when terminated.
    pub cause: Option<(u8, u8)>,
    pub information_quality: u8,
}

impl Denm {
    /// When the event stops being valid: detection time + validity duration (EN 302 637-3 §8.2.2).
    pub fn expiry(&self) -> TimestampIts {
        TimestampIts(self.detection_time.0 + self.validity_duration_s as u64 * 1000)
    }
}

/// Encodes a DENM in its own version.
pub fn encode_denm(d: &Denm) -> Result<Vec<u8>, V2xError> {
    if d.validity_duration_s > 86_400 {
        return Err(V2xError::Invalid(format!("validity_duration_s {} exceeds 86400", d.validity_duration_s)));
    }
    if let Some(t) = d.transmission_interval_ms {
        if !(1..=10_000).contains(&t) {
            return Err(V2xError::Invalid(format!("transmission_interval_ms {t} is outside 1..10000")));
        }
    }
    if d.termination.is_none() && d.cause.is_none() {
        return Err(V2xError::Invalid("cause: a DENM without termination needs an event type".into()));
    }
    match d.version {
        DenmVersion::V1 => encode_v1(d),
        DenmVersion::V2 => encode_v2(d),
    }
}

/// The management container and the fields every release shares, one shape over both CDD
/// releases (EN 302 637-3 V1.3.1 / TS 103 831 V2.2.1 keep its fields and their order;
/// only the type names differ): `$cdd`/`$denm` are the release's modules, the idents its names
/// for the action id, station id, validity and transmission interval types.
macro_rules! denm_management {
    (encode $d:expr, $cdd:ident, $denm:ident, $position:path, $action_id:ident, $station_id:ident, $validity:ident, $interval:ident) => {
        $denm::ManagementContainer::new(
            $cdd::$action_id::new(
                $cdd::$station_id($d.action_id.originating_station_id),
                $cdd::SequenceNumber($d.action_id.sequence_number),
            ),
            $cdd::TimestampIts($d.detection_time.0),
            $cdd::TimestampIts($d.reference_time.0),
            $d.termination.map(|t| match t {
                Termination::Cancellation => $denm::Termination::isCancellation,
                Termination::Negation => $denm::Termination::isNegation,
            }),
            $position(&$d.event_position),
            None,
            None,
            $cdd::$validity($d.validity_duration_s),
            $d.transmission_interval_ms.map($cdd::$interval),
            $cdd::StationType($d.station_type),
        )
    };
    (decode $asn:expr, $denm:ident, $version:expr, $position:path, $cause:expr, $quality:expr) => {{
        let m = &$asn.denm.management;
        Denm {
            version: $version,
            station_id: $asn.header.station_id.0,
            action_id: ActionId {
                originating_station_id: m.action_id.originating_station_id.0,
                sequence_number: m.action_id.sequence_number.0,
            },
            detection_time: TimestampIts(m.detection_time.0),
            reference_time: TimestampIts(m.reference_time.0),
            termination: m.termination.map(|t| match t {
                $denm::Termination::isCancellation => Termination::Cancellation,
                $denm::Termination::isNegation => Termination::Negation,
            }),
            event_position: $position(&m.event_position),
            validity_duration_s: m.validity_duration.0,
            transmission_interval_ms: m.transmission_interval.as_ref().map(|t| t.0),
            station_type: m.station_type.0,
            cause: $cause,
            information_quality: $quality,
        }
    }};
}

fn encode_v1(d: &Denm) -> Result<Vec<u8>, V2xError> {
    let mc = denm_management!(encode d, cdd1, v1, crate::position::reference_position_v1, ActionID, StationID, ValidityDuration, TransmissionInterval);
    let (situation, location) = match (d.termination, d.cause) {
        (None, Some((cc, scc))) => (
            Some(v1::SituationContainer::new(
                cdd1::InformationQuality(d.information_quality.min(7)),
                cdd1::CauseCode::new(cdd1::CauseCodeType(cc), cdd1::SubCauseCodeType(scc)),
                None,
                None,
            )),
            Some(v1::LocationContainer::new(None, None, cdd1::Traces(vec![cdd1::PathHistory(vec![])]), None)),
        ),
        _ => (None, None),
    };
    let asn = v1::DENM::new(
        cdd1::ItsPduHeader::new(1, MESSAGE_ID_DENM, cdd1::StationID(d.station_id)),
        v1::DecentralizedEnvironmentalNotificationMessage::new(mc, situation, location, None),
    );
    rasn::uper::encode(&asn).map_err(|e| V2xError::Encode(format!("DENM v1: {e}")))
}

/// Maps the named TS 102 894-2 V2.2.1 cause codes between (causeCode, subCauseCode) and the
/// `CauseCodeChoice` alternative that carries them. Reserved codes are not sent.
macro_rules! cause_codes {
    ($($variant:ident = $cc:literal : $sub:ident),* $(,)?) => {
        fn cause_to_choice(cc: u8, scc: u8) -> Option<cdd2::CauseCodeChoice> {
            match cc {
                $($cc => Some(cdd2::CauseCodeChoice::$variant(cdd2::$sub(scc))),)*
                _ => None,
            }
        }
        fn cause_from_choice(c: &cdd2::CauseCodeChoice) -> Option<(u8, u8)> {
            match c {
                $(cdd2::CauseCodeChoice::$variant(s) => Some(($cc, s.0)),)*
                _ => None,
            }
        }
    };
}
cause_codes! {
    trafficCondition1 = 1: TrafficConditionSubCauseCode,
    accident2 = 2: AccidentSubCauseCode,
    roadworks3 = 3: RoadworksSubCauseCode,
    impassability5 = 5: ImpassabilitySubCauseCode,
    adverseWeatherCondition_Adhesion6 = 6: AdverseWeatherConditionAdhesionSubCauseCode,
    aquaplaning7 = 7: SubCauseCodeType,
    hazardousLocation_SurfaceCondition9 = 9: HazardousLocationSurfaceConditionSubCauseCode,
    hazardousLocation_ObstacleOnTheRoad10 = 10: HazardousLocationObstacleOnTheRoadSubCauseCode,
    hazardousLocation_AnimalOnTheRoad11 = 11: HazardousLocationAnimalOnTheRoadSubCauseCode,
    humanPresenceOnTheRoad12 = 12: HumanPresenceOnTheRoadSubCauseCode,
    wrongWayDriving14 = 14: WrongWayDrivingSubCauseCode,
    rescueAndRecoveryWorkInProgress15 = 15: RescueAndRecoveryWorkInProgressSubCauseCode,
    adverseWeatherCondition_ExtremeWeatherCondition17 = 17: AdverseWeatherConditionExtremeWeatherConditionSubCauseCode,
    adverseWeatherCondition_Visibility18 = 18: AdverseWeatherConditionVisibilitySubCauseCode,
    adverseWeatherCondition_Precipitation19 = 19: AdverseWeatherConditionPrecipitationSubCauseCode,
    violence20 = 20: SubCauseCodeType,
    slowVehicle26 = 26: SlowVehicleSubCauseCode,
    dangerousEndOfQueue27 = 27: DangerousEndOfQueueSubCauseCode,
    publicTransportVehicleApproaching28 = 28: SubCauseCodeType,
    vehicleBreakdown91 = 91: VehicleBreakdownSubCauseCode,
    postCrash92 = 92: PostCrashSubCauseCode,
    humanProblem93 = 93: HumanProblemSubCauseCode,
    stationaryVehicle94 = 94: StationaryVehicleSubCauseCode,
    emergencyVehicleApproaching95 = 95: EmergencyVehicleApproachingSubCauseCode,
    hazardousLocation_DangerousCurve96 = 96: HazardousLocationDangerousCurveSubCauseCode,
    collisionRisk97 = 97: CollisionRiskSubCauseCode,
    signalViolation98 = 98: SignalViolationSubCauseCode,
    dangerousSituation99 = 99: DangerousSituationSubCauseCode,
    railwayLevelCrossing100 = 100: RailwayLevelCrossingSubCauseCode,
}

fn encode_v2(d: &Denm) -> Result<Vec<u8>, V2xError> {
    let mc = denm_management!(encode d, cdd2, v2, crate::position::reference_position_v2, ActionId, StationId, DeltaTimeSecond, DeltaTimeMilliSecondPositive);
    // TS 103 831 V2.2.1 DenmPayload: (termination ABSENT, situation PRESENT, location PRESENT) |
    // (termination PRESENT, situation/location/alacarte ABSENT).
    let (situation, location) = match (d.termination, d.cause) {
        (None, Some((cc, scc))) => {
            let choice = cause_to_choice(cc, scc)
                .ok_or_else(|| V2xError::Invalid(format!("cause: causeCode {cc} is reserved in CDD V2.2.1")))?;
            (
                Some(v2::SituationContainer::new(
                    cdd2::InformationQuality(d.information_quality.max(1)),
                    cdd2::CauseCodeV2::new(choice),
                    None,
                    None,
                    None,
                )),
                Some(v2::LocationContainer::new(None, None, cdd2::Traces(vec![cdd2::Path(vec![])]), None, None)),
            )
        }
        _ => (None, None),
    };
    let asn = v2::DENM::new(
        cdd2::ItsPduHeader::new(
            cdd2::OrdinalNumber1B(2),
            cdd2::MessageId(MESSAGE_ID_DENM),
            cdd2::StationId(d.station_id),
        ),
        v2::DenmPayload::new(mc, situation, location, None),
    );
    rasn::uper::encode(&asn).map_err(|e| V2xError::Encode(format!("DENM v2: {e}")))
}

/// Decodes a DENM of the given version.
pub fn decode_denm(bytes: &[u8], version: DenmVersion) -> Result<Denm, V2xError> {
    match version {
        DenmVersion::V1 => decode_v1(bytes),
        DenmVersion::V2 => decode_v2(bytes),
    }
}

fn decode_v1(bytes: &[u8]) -> Result<Denm, V2xError> {
    let asn: v1::DENM = rasn::uper::decode(bytes).map_err(|e| V2xError::Decode(format!("DENM v1: {e}")))?;
    let situation = asn.denm.situation.as_ref();
    Ok(denm_management!(decode asn, v1, DenmVersion::V1, crate::position::geo_from_v1,
        situation.map(|s| (s.event_type.cause_code.0, s.event_type.sub_cause_code.0)),
        situation.map_or(0, |s| s.information_quality.0)))
}

fn decode_v2(bytes: &[u8]) -> Result<Denm, V2xError> {
    let asn: v2::DENM = rasn::uper::decode(bytes).map_err(|e| V2xError::Decode(format!("DENM v2: {e}")))?;
    let m = &asn.denm.management;
    let p = &asn.denm;
    match (m.termination.is_some(), p.situation.is_some(), p.location.is_some(), p.alacarte.is_some()) {
        (false, true, true, _) | (true, false, false, false) => {}
        _ => {
            return Err(V2xError::Invalid(
                "DENM v2: situation/location presence does not match termination (TS 103 831 DenmPayload)".into(),
            ))
        }
    }
    let situation = p.situation.as_ref();
    Ok(denm_management!(decode asn, v2, DenmVersion::V2, crate::position::geo_from_v2,
        situation.and_then(|s| cause_from_choice(&s.event_type.cc_and_scc)),
        situation.map_or(0, |s| s.information_quality.0)))
}

/// (Fuzz seeds, benchmarks and tests use it; it fills in every optional part we send.)
/// An example: a road-works DENM of either version, with a transmission interval.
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
        station_type: crate::cam::station_type::ROAD_SIDE_UNIT,
        cause: Some((CAUSE_ROADWORKS, 0)),
        information_quality: 3,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_both_versions() {
        for v in [DenmVersion::V1, DenmVersion::V2] {
            let d = sample_denm(v);
            let back = decode_denm(&encode_denm(&d).unwrap(), v).unwrap();
            assert_eq!(back.action_id, d.action_id);
            assert_eq!(back.transmission_interval_ms, Some(500));
            assert_eq!(back.validity_duration_s, 600);
            assert_eq!(back.cause, Some((3, 0)));
            assert_eq!(back.expiry(), TimestampIts(700_000_600_000));
            assert_eq!(back.termination, None);
        }
    }

    #[test]
    fn termination_drops_situation_in_v2() {
        let mut d = sample_denm(DenmVersion::V2);
        d.termination = Some(Termination::Cancellation);
        let back = decode_denm(&encode_denm(&d).unwrap(), DenmVersion::V2).unwrap();
        assert_eq!(back.termination, Some(Termination::Cancellation));
        assert_eq!(back.cause, None);
    }

    #[test]
    fn v2_presence_rule_is_checked_on_decode() {
        // A v2 DENM without termination and without situation violates TS 103 831.
        let d = sample_denm(DenmVersion::V2);
        let mut asn: v2::DENM = rasn::uper::decode(&encode_denm(&d).unwrap()).unwrap();
        asn.denm.situation = None;
        let bytes = rasn::uper::encode(&asn).unwrap();
        let err = decode_denm(&bytes, DenmVersion::V2).unwrap_err().to_string();
        assert!(err.contains("presence"), "{err}");
    }

    #[test]
    fn out_of_range_fields_are_refused() {
        let mut d = sample_denm(DenmVersion::V1);
        d.transmission_interval_ms = Some(0);
        assert!(encode_denm(&d).unwrap_err().to_string().contains("transmission_interval_ms"));
        let mut d = sample_denm(DenmVersion::V2);
        d.cause = Some((4, 0));
        assert!(encode_denm(&d).unwrap_err().to_string().contains("reserved"));
    }
}
