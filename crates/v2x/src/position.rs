//! WGS84 positions ↔ the CDD's `ReferencePosition`, for both CDD releases.
//!
//! CAM 1.4.1 and DENM 1.3.1 use CDD V1.3.1 (`its_container`), CPM 2.1.1 and DENM 2.2.1 use
//! CDD V2.2.1 (`etsi_its_cdd`). The two generated `ReferencePosition` types are distinct Rust
//! types with the same fields (TS 102 894-2: latitude/longitude in 0.1 µdeg, the 95 %
//! confidence ellipse in cm, altitude in cm), so one macro writes both conversions and they
//! cannot drift apart.

use crate::{units, GeoPosition};

/// DE_AltitudeValue "unavailable" (800001, TS 102 894-2).
const ALTITUDE_UNAVAILABLE: i32 = 800_001;
/// DE_SemiAxisLength "unavailable".
const SEMI_AXIS_UNAVAILABLE: u16 = 4095;

/// Writes `$to` and `$from` against the CDD module imported as `cdd` where it is expanded.
macro_rules! reference_position_conversions {
    ($to:ident, $from:ident) => {
        /// A [`GeoPosition`] as this CDD release's `ReferencePosition`.
        pub(crate) fn $to(p: &GeoPosition) -> cdd::ReferencePosition {
            // SemiAxisLength: 0.01 m rounded up, 1..4093; 4094 = out of range; 4095 = unavailable.
            let semi =
                |m: f64| cdd::SemiAxisLength(units::confidence_to_etsi(m, 0.01, 4093, 4094, SEMI_AXIS_UNAVAILABLE));
            cdd::ReferencePosition::new(
                cdd::Latitude(units::latitude_to_etsi(p.lat_deg)),
                cdd::Longitude(units::longitude_to_etsi(p.lon_deg)),
                cdd::PosConfidenceEllipse::new(
                    semi(p.semi_major_m),
                    semi(p.semi_minor_m),
                    cdd::HeadingValue(units::heading_to_etsi(p.semi_major_orientation_deg)),
                ),
                cdd::Altitude::new(
                    cdd::AltitudeValue(
                        p.altitude_m.map_or(ALTITUDE_UNAVAILABLE, |a| units::metres_to_cm(a, -100_000, 800_000)),
                    ),
                    cdd::AltitudeConfidence::unavailable,
                ),
            )
        }

        /// This CDD release's `ReferencePosition` as a [`GeoPosition`] (unavailable → NaN / None).
        pub(crate) fn $from(p: &cdd::ReferencePosition) -> GeoPosition {
            let ellipse = &p.position_confidence_ellipse;
            GeoPosition {
                lat_deg: units::latitude_from_etsi(p.latitude.0).unwrap_or(f64::NAN),
                lon_deg: units::longitude_from_etsi(p.longitude.0).unwrap_or(f64::NAN),
                altitude_m: (p.altitude.altitude_value.0 != ALTITUDE_UNAVAILABLE)
                    .then(|| p.altitude.altitude_value.0 as f64 / 100.0),
                semi_major_m: units::semi_axis_from_etsi(ellipse.semi_major_confidence.0),
                semi_minor_m: units::semi_axis_from_etsi(ellipse.semi_minor_confidence.0),
                semi_major_orientation_deg: units::heading_from_etsi(ellipse.semi_major_orientation.0).unwrap_or(0.0),
            }
        }
    };
}

mod release1 {
    use super::{units, GeoPosition, ALTITUDE_UNAVAILABLE, SEMI_AXIS_UNAVAILABLE};
    use c_its_parser::standards::cdd_1_3_1_1::its_container as cdd;
    reference_position_conversions!(reference_position_v1, geo_from_v1);
}

mod release2 {
    use super::{units, GeoPosition, ALTITUDE_UNAVAILABLE, SEMI_AXIS_UNAVAILABLE};
    use c_its_parser::standards::cdd_2_2_1::etsi_its_cdd as cdd;
    reference_position_conversions!(reference_position_v2, geo_from_v2);
}

pub(crate) use release1::{geo_from_v1, reference_position_v1};
pub(crate) use release2::{geo_from_v2, reference_position_v2};
