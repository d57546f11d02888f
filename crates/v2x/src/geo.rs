//! Geodesy for the whole workspace, on the WGS84 ellipsoid with Karney's algorithms
//! (`geographiclib-rs`): distances between GPS fixes (calibration wizard, KPIs) and the local
//! East/North plane a site works in (the robot's map, CPM object offsets); and the one planar
//! polyline with arc length ([`Polyline`]) that the pole's and the robot's road lines are.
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
        let (s12, azi1, _azi2, _a12): (f64, f64, f64, f64) =
            Geodesic::wgs84().inverse(self.lat0_deg, self.lon0_deg, lat_deg, lon_deg);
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

/// A planar polyline parameterised by arc length: the workspace's one road line, used for the
/// camera's reference line in pixels (polecam), the lane-centre road line on the ground
/// (polecam's ground model) and the main road in the robot's local plane (moderator).
#[derive(Debug, Clone, PartialEq)]
pub struct Polyline {
    points: Vec<(f64, f64)>,
    /// Arc length at each vertex.
    cumulative: Vec<f64>,
}

/// Why points do not make a [`Polyline`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PolylineError {
    #[error("needs at least 2 points, got {0}")]
    TooFewPoints(usize),
    #[error("segment {0} has zero length")]
    ZeroLengthSegment(usize),
}

/// The nearest point of a [`Polyline`] to a point, and where that point lies from it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Foot {
    /// Arc length from the first vertex (m or px), extended beyond both ends.
    pub along_m: f64,
    /// Signed distance from the line, positive to the left of its direction.
    pub lateral_m: f64,
    /// Unit direction of the line there.
    pub direction: (f64, f64),
}

impl Polyline {
    /// The shortest segment accepted: below it the direction is numerical noise (the same
    /// floor for pixels and metres; a real road or image line is many orders above it).
    pub const MIN_SEGMENT: f64 = 1e-6;

    pub fn new(points: Vec<(f64, f64)>) -> Result<Self, PolylineError> {
        if points.len() < 2 {
            return Err(PolylineError::TooFewPoints(points.len()));
        }
        let mut cumulative = Vec::with_capacity(points.len());
        cumulative.push(0.0);
        for (i, w) in points.windows(2).enumerate() {
            let len = (w[1].0 - w[0].0).hypot(w[1].1 - w[0].1);
            if !(len > Self::MIN_SEGMENT && len.is_finite()) {
                return Err(PolylineError::ZeroLengthSegment(i));
            }
            cumulative.push(cumulative[i] + len);
        }
        Ok(Self { points, cumulative })
    }

    pub fn points(&self) -> &[(f64, f64)] {
        &self.points
    }

    pub fn length(&self) -> f64 {
        *self.cumulative.last().expect("at least two vertices")
    }

    fn segment(&self, i: usize) -> ((f64, f64), (f64, f64), f64) {
        let (a, b) = (self.points[i], self.points[i + 1]);
        let len = self.cumulative[i + 1] - self.cumulative[i];
        (a, ((b.0 - a.0) / len, (b.1 - a.1) / len), len)
    }

    /// The nearest point of the line to (x, y). The end segments are extended beyond the
    /// ends, so `along_m < 0` lies before the first vertex and `> length()` beyond the last.
    pub fn foot(&self, x: f64, y: f64) -> Foot {
        let last = self.points.len() - 2;
        let mut best = (f64::INFINITY, Foot { along_m: 0.0, lateral_m: 0.0, direction: (1.0, 0.0) });
        for i in 0..=last {
            let (a, dir, len) = self.segment(i);
            let mut t = (x - a.0) * dir.0 + (y - a.1) * dir.1;
            if i > 0 {
                t = t.max(0.0);
            }
            if i < last {
                t = t.min(len);
            }
            let (px, py) = (a.0 + t * dir.0, a.1 + t * dir.1);
            let dist2 = (x - px).powi(2) + (y - py).powi(2);
            if dist2 < best.0 {
                // Left of the direction: the cross product dir × (p − foot) is positive.
                let lateral = dir.0 * (y - py) - dir.1 * (x - px);
                best = (dist2, Foot { along_m: self.cumulative[i] + t, lateral_m: lateral, direction: dir });
            }
        }
        best.1
    }

    /// The index of the segment that holds arc length `s` (the end segments beyond the ends).
    fn segment_at(&self, s: f64) -> usize {
        let last = self.points.len() - 2;
        (0..=last).find(|&i| s <= self.cumulative[i + 1]).unwrap_or(last)
    }

    /// The point at arc length `s`, clamped to the line.
    pub fn point_at(&self, s: f64) -> (f64, f64) {
        let s = s.clamp(0.0, self.length());
        let i = self.segment_at(s);
        let (a, dir, _) = self.segment(i);
        let t = s - self.cumulative[i];
        (a.0 + t * dir.0, a.1 + t * dir.1)
    }

    /// The point at arc length `s` (the end segments extended) moved `lateral` to the left of
    /// the line, with the line's unit direction there.
    pub fn offset_point(&self, s: f64, lateral: f64) -> ((f64, f64), (f64, f64)) {
        let i = self.segment_at(s);
        let (a, dir, _) = self.segment(i);
        let t = s - self.cumulative[i];
        ((a.0 + t * dir.0 - lateral * dir.1, a.1 + t * dir.1 + lateral * dir.0), dir)
    }

    /// The line's unit direction at arc length `s` (the first segment before the start, the
    /// last beyond the end).
    pub fn direction_at(&self, s: f64) -> (f64, f64) {
        self.segment(self.segment_at(s)).1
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

#[cfg(test)]
mod polyline_tests {
    use super::*;

    #[test]
    fn foot_along_lateral_and_extension() {
        let r = Polyline::new(vec![(-100.0, 0.0), (0.0, 0.0), (100.0, 100.0)]).unwrap();
        let p = r.foot(-50.0, 5.0);
        assert!((p.along_m - 50.0).abs() < 1e-9 && (p.lateral_m - 5.0).abs() < 1e-9);
        assert_eq!(p.direction, (1.0, 0.0));
        assert!((r.foot(50.0, 50.0).along_m - (100.0 + 50.0 * 2f64.sqrt())).abs() < 1e-9);
        // Beyond the start: negative arc length; right of the line: negative lateral.
        assert!((r.foot(-120.0, 0.0).along_m + 20.0).abs() < 1e-9);
        assert!((r.foot(-50.0, -3.0).lateral_m + 3.0).abs() < 1e-9);
        assert_eq!(r.point_at(50.0), (-50.0, 0.0));
        assert_eq!(r.point_at(-10.0), (-100.0, 0.0));
        let ((x, y), dir) = r.offset_point(50.0, 2.0);
        assert!((x + 50.0).abs() < 1e-12 && (y - 2.0).abs() < 1e-12 && dir == (1.0, 0.0));
        let s2 = 2f64.sqrt() / 2.0;
        let d = r.direction_at(150.0);
        assert!((d.0 - s2).abs() < 1e-12 && (d.1 - s2).abs() < 1e-12);
    }

    #[test]
    fn degenerate_lines_are_refused() {
        assert_eq!(Polyline::new(vec![(0.0, 0.0)]), Err(PolylineError::TooFewPoints(1)));
        assert_eq!(Polyline::new(vec![(0.0, 0.0), (1.0, 0.0), (1.0, 0.0)]), Err(PolylineError::ZeroLengthSegment(1)));
        assert_eq!(Polyline::new(vec![(0.0, 0.0), (f64::NAN, 0.0)]), Err(PolylineError::ZeroLengthSegment(0)));
    }
}
