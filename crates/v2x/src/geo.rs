//! Geodesy for the whole workspace, on the WGS84 ellipsoid with Karney's algorithms
//! (`geographiclib-rs`): distances between GPS fixes (calibration wizard, KPIs) and the local
//! East/North plane a site works in (the robot's map, CPM object offsets).
//!
//! The local plane is the azimuthal equidistant projection about its origin: a point's
//! (east, north) is its geodesic distance from the origin along the geodesic's azimuth there.
//! Distances and bearings from the origin are therefore exact, and within the few hundred
//! metres a site spans the plane's distortion between two other points stays in the
//! millimetres.

use geographiclib_rs::{DirectGeodesic, Geodesic, InverseGeodesic};

/// Geodesic distance between two WGS84 points, metres.
pub fn geodesic_distance_m(lat1: f64, lon1: f64, lat2: f64, lon2: f64) -> f64 {
    Geodesic::wgs84().inverse(lat1, lon1, lat2, lon2)
}

/// The point `distance_m` from (lat, lon) along azimuth `azimuth_deg` (clockwise from North).
pub fn geodesic_destination(lat: f64, lon: f64, azimuth_deg: f64, distance_m: f64) -> (f64, f64) {
    Geodesic::wgs84().direct(lat, lon, azimuth_deg, distance_m)
}

/// A local East/North plane about a WGS84 origin (metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalFrame {
    pub lat0_deg: f64,
    pub lon0_deg: f64,
}

impl LocalFrame {
    pub fn new(lat0_deg: f64, lon0_deg: f64) -> Self {
        Self { lat0_deg, lon0_deg }
    }

    /// (east, north) metres of a WGS84 point; NaN for a non-finite input.
    pub fn to_local(&self, lat_deg: f64, lon_deg: f64) -> (f64, f64) {
        if !(lat_deg.is_finite() && lon_deg.is_finite()) {
            return (f64::NAN, f64::NAN);
        }
        let (s12, azi1, _azi2, _a12): (f64, f64, f64, f64) = Geodesic::wgs84().inverse(self.lat0_deg, self.lon0_deg, lat_deg, lon_deg);
        let a = azi1.to_radians();
        (s12 * a.sin(), s12 * a.cos())
    }

    /// WGS84 (lat, lon) of a local point.
    pub fn to_wgs84(&self, east_m: f64, north_m: f64) -> (f64, f64) {
        let distance = east_m.hypot(north_m);
        let azimuth = east_m.atan2(north_m).to_degrees();
        geodesic_destination(self.lat0_deg, self.lon0_deg, azimuth, distance)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn geodesy_against_published_values() {
        // WGS84: 1° of latitude at the equator is 110 574.389 m, 1° of longitude 111 319.491 m.
        assert!((geodesic_distance_m(0.0, 0.0, 1.0, 0.0) - 110_574.389).abs() < 0.01);
        assert!((geodesic_distance_m(0.0, 0.0, 0.0, 1.0) - 111_319.491).abs() < 0.01);
        let (lat, lon) = geodesic_destination(52.2671, 10.521, 90.0, 120.0);
        assert!((geodesic_distance_m(52.2671, 10.521, lat, lon) - 120.0).abs() < 1e-6);
    }

    #[test]
    fn local_frame_round_trips_and_keeps_distances() {
        let f = LocalFrame::new(52.2671, 10.5210);
        let (e, n) = f.to_local(52.2680, 10.5230);
        let (lat, lon) = f.to_wgs84(e, n);
        assert!((lat - 52.2680).abs() < 1e-9 && (lon - 10.5230).abs() < 1e-9);
        assert!((e.hypot(n) - geodesic_distance_m(52.2671, 10.5210, 52.2680, 10.5230)).abs() < 1e-6);
        // Due east stays on the x axis; the origin is (0, 0).
        let (lat, lon) = f.to_wgs84(100.0, 0.0);
        let (e, n) = f.to_local(lat, lon);
        assert!((e - 100.0).abs() < 1e-6 && n.abs() < 1e-6);
        assert_eq!(f.to_local(52.2671, 10.5210), (0.0, 0.0));
        // Between two points 200 m apart, the plane agrees with the ellipsoid to a millimetre.
        let (a, b) = (f.to_wgs84(-100.0, 20.0), f.to_wgs84(100.0, -20.0));
        let plane = 200.0f64.hypot(40.0);
        assert!((geodesic_distance_m(a.0, a.1, b.0, b.1) - plane).abs() < 1e-3);
        assert!(f.to_local(f64::NAN, 1.0).0.is_nan());
    }
}
