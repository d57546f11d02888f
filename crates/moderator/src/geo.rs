//! The main road's reference line in the robot's local East/North plane. The plane, the
//! polyline and every geodesic computation come from [`v2x::geo`], the workspace's one geodesy.

use v2x::geo::Polyline;
pub use v2x::geo::{Foot as OnRoad, LocalFrame};

/// The main road's centre line in local metres, parameterised by arc length (`along_m` of an
/// [`OnRoad`] is counted from its first point, extended beyond both ends).
#[derive(Debug, Clone, PartialEq)]
pub struct RoadLine(Polyline);

impl RoadLine {
    pub fn new(points: Vec<(f64, f64)>) -> Result<Self, String> {
        Polyline::new(points).map(Self).map_err(|e| format!("road line {e}"))
    }

    pub fn length(&self) -> f64 {
        self.0.length()
    }

    pub fn project(&self, e: f64, n: f64) -> OnRoad {
        self.0.foot(e, n)
    }

    /// The local point at arc length s (clamped to the line).
    pub fn point_at(&self, s: f64) -> (f64, f64) {
        self.0.point_at(s)
    }

    /// The local point at arc length s, beyond the line's ends on its straight extension (as
    /// [`RoadLine::project`] counts along-road positions there).
    pub fn point_at_extended(&self, s: f64) -> (f64, f64) {
        let len = self.length();
        let end = s.clamp(0.0, len);
        let (e, n) = self.0.point_at(end);
        let (de, dn) = self.0.direction_at(end);
        (e + de * (s - end), n + dn * (s - end))
    }

    /// Heading (degrees clockwise from North) of the line at arc length s.
    pub fn heading_at(&self, s: f64) -> f64 {
        let (e, n) = self.0.direction_at(s);
        e.atan2(n).to_degrees().rem_euclid(360.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projection_along_and_lateral() {
        let r = RoadLine::new(vec![(-100.0, 0.0), (0.0, 0.0), (100.0, 100.0)]).unwrap();
        let p = r.project(-50.0, 5.0);
        assert!((p.along_m - 50.0).abs() < 1e-9 && (p.lateral_m - 5.0).abs() < 1e-9);
        assert_eq!(p.direction, (1.0, 0.0));
        let p = r.project(50.0, 50.0);
        assert!((p.along_m - (100.0 + 50.0 * 2f64.sqrt())).abs() < 1e-9);
        // Beyond the start: negative along.
        assert!((r.project(-120.0, 0.0).along_m + 20.0).abs() < 1e-9);
        assert!((r.heading_at(10.0) - 90.0).abs() < 1e-9);
        assert!((r.heading_at(150.0) - 45.0).abs() < 1e-9);
    }
}
