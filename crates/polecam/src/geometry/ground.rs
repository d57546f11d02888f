//! The site's ground model: where on the road a pixel lies.
//!
//! Two models, one answer ([`GroundPoint`]: East/North from the calibration origin, distance
//! along the road, lateral offset, the road direction there):
//! - [`GroundModel::Plane`]: a planar homography from the image to the local ground plane,
//!   fitted by the wizard from GPS points in several lanes (Hartley & Zisserman, Multiple View
//!   Geometry, §4.1 normalised DLT). For a pinhole camera over a flat road this is exact, the
//!   perspective included (its along-road part is the projective d = A + B/(s₀ − s)), and it
//!   places a vehicle in its own lane rather than on the calibrated one.
//! - [`GroundModel::Line`]: the seed paper's 1-D model, d = f(s) along the reference line, the
//!   object placed on the lane centre at that distance. Selectable, and the fallback for
//!   calibrations from one lane only.
//!
//! "Distance along the road" has one definition everywhere (JSON, CPM, moderator): arc length
//! along the lane-centre polyline ([`RoadLine`]), measured from the point of the line nearest the
//! calibration origin (the pole), positive in the camera's viewing direction.

use super::{DistanceModel, ReferenceLine};
use v2x::geo::Polyline;

/// Image (u, v, 1) → ground (East, North, w) in metres from the calibration origin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Homography {
    pub h: [[f64; 3]; 3],
    /// Sign of w for pixels below the horizon (the calibration points'); the other sign lies
    /// above the horizon, where the ground plane is not seen.
    pub w_sign: f64,
}

impl Homography {
    /// Ground point of a pixel, `None` at or above the horizon.
    pub fn apply(&self, u: f64, v: f64) -> Option<(f64, f64)> {
        let h = &self.h;
        let x = h[0][0] * u + h[0][1] * v + h[0][2];
        let y = h[1][0] * u + h[1][1] * v + h[1][2];
        let w = h[2][0] * u + h[2][1] * v + h[2][2];
        let ws = w * self.w_sign;
        if !(ws > 1e-12) {
            return None;
        }
        let (e, n) = (x / w, y / w);
        (e.is_finite() && n.is_finite()).then_some((e, n))
    }

    /// The pixel that sees a ground point: the inverse mapping (for drawing the calibrated lanes
    /// onto a frame); `None` where the matrix is singular or the point lies behind the camera.
    pub fn image_of(&self, east_m: f64, north_m: f64) -> Option<(f64, f64)> {
        let m = nalgebra::Matrix3::from_fn(|r, c| self.h[r][c]);
        let p = m.try_inverse()? * nalgebra::Vector3::new(east_m, north_m, 1.0);
        let (u, v) = (p.x / p.z, p.y / p.z);
        // The forward map must give this point back from the visible side of the horizon.
        self.apply(u, v).filter(|&(e, n)| (e - east_m).hypot(n - north_m) < 1e-3 * (1.0 + east_m.hypot(north_m)))?;
        Some((u, v))
    }
}

/// The lane-centre polyline on the ground (East/North metres from the calibration origin),
/// ordered in the direction of increasing distance.
#[derive(Debug, Clone, PartialEq)]
pub struct RoadLine {
    line: Polyline,
    /// Arc length of the point nearest the origin: distances are counted from there.
    origin_arc_m: f64,
}

impl RoadLine {
    pub fn new(points: &[(f64, f64)]) -> Result<Self, String> {
        let line = Polyline::new(points.to_vec()).map_err(|e| e.to_string())?;
        let origin_arc_m = line.foot(0.0, 0.0).along_m;
        Ok(Self { line, origin_arc_m })
    }

    pub fn points(&self) -> &[(f64, f64)] {
        self.line.points()
    }

    /// (distance along the road from the origin's foot, lateral offset (left of the
    /// direction is positive), unit direction); the end segments extend beyond the ends.
    pub fn locate(&self, e: f64, n: f64) -> (f64, f64, (f64, f64)) {
        let f = self.line.foot(e, n);
        (f.along_m - self.origin_arc_m, f.lateral_m, f.direction)
    }

    /// The ground point at a distance along the road and a lateral offset, with the direction.
    pub fn point_at(&self, along_m: f64, lateral_m: f64) -> ((f64, f64), (f64, f64)) {
        self.line.offset_point(along_m + self.origin_arc_m, lateral_m)
    }
}

/// Where on the road a pixel lies.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GroundPoint {
    pub east_m: f64,
    pub north_m: f64,
    pub along_m: f64,
    pub lateral_m: f64,
    /// Unit vector (East, North) of the road direction (increasing distance) there.
    pub direction: (f64, f64),
    /// Outside the calibrated range.
    pub extrapolated: bool,
}

#[derive(Debug, Clone)]
pub enum GroundModel {
    Plane { homography: Homography, road: RoadLine, along_range_m: (f64, f64) },
    Line { line: ReferenceLine, distance: DistanceModel, road: RoadLine },
}

impl GroundModel {
    /// The ground point of a pixel; `None` where the pixel sees no ground.
    pub fn locate(&self, u: f64, v: f64) -> Option<GroundPoint> {
        match self {
            Self::Plane { homography, road, along_range_m } => {
                let (e, n) = homography.apply(u, v)?;
                let (along_m, lateral_m, direction) = road.locate(e, n);
                let extrapolated = along_m < along_range_m.0 || along_m > along_range_m.1;
                Some(GroundPoint { east_m: e, north_m: n, along_m, lateral_m, direction, extrapolated })
            }
            Self::Line { line, distance, road } => {
                let (d, extrapolated) = distance.distance(line.project(u, v));
                if !d.is_finite() {
                    return None;
                }
                let ((e, n), direction) = road.point_at(d, 0.0);
                Some(GroundPoint { east_m: e, north_m: n, along_m: d, lateral_m: 0.0, direction, extrapolated })
            }
        }
    }

    /// |∂(distance along the road)/∂v| at a pixel (m per pixel row): how much one pixel of the
    /// box's bottom edge moves the distance there.
    pub fn along_slope_m_per_px(&self, u: f64, v: f64) -> Option<f64> {
        let a = self.locate(u, v - 0.5)?;
        let b = self.locate(u, v + 0.5)?;
        let slope = (a.along_m - b.along_m).abs();
        slope.is_finite().then_some(slope)
    }

    pub fn road(&self) -> &RoadLine {
        match self {
            Self::Plane { road, .. } | Self::Line { road, .. } => road,
        }
    }

    pub fn name(&self) -> &'static str {
        match self {
            Self::Plane { .. } => "plane",
            Self::Line { .. } => "line",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A flat road written down (north = 4000 / (v − 100), east = 8 (u − 320) / (v − 100)):
    /// the inverse finds the pixel back, and a point behind the camera has none.
    #[test]
    fn the_homography_maps_ground_points_back_to_their_pixels() {
        let h = Homography { h: [[8.0, 0.0, -2560.0], [0.0, 0.0, 4000.0], [0.0, 1.0, -100.0]], w_sign: 1.0 };
        let (u, v) = h.image_of(1.75, 40.0).unwrap();
        assert!((u - (320.0 + 1.75 * 100.0 / 8.0)).abs() < 1e-9 && (v - 200.0).abs() < 1e-9, "({u}, {v})");
        assert!(h.image_of(0.0, -40.0).is_none(), "behind the camera");
    }

    #[test]
    fn road_line_measures_from_the_origins_foot() {
        // A lane 4 m north of the pole running east.
        let road = RoadLine::new(&[(-10.0, 4.0), (100.0, 4.0)]).unwrap();
        let (along, lateral, dir) = road.locate(10.0, 4.0);
        assert!((along - 10.0).abs() < 1e-9 && lateral.abs() < 1e-9 && dir == (1.0, 0.0));
        // The pole itself: 4 m to the right (south) of the lane.
        let (along, lateral, _) = road.locate(0.0, 0.0);
        assert!(along.abs() < 1e-9 && (lateral + 4.0).abs() < 1e-9, "{along} {lateral}");
        let ((e, n), _) = road.point_at(20.0, 3.5);
        assert!((e - 20.0).abs() < 1e-9 && (n - 7.5).abs() < 1e-9);
    }

    #[test]
    fn curved_road_arc_length() {
        let road = RoadLine::new(&[(0.0, 0.0), (10.0, 0.0), (10.0, 10.0)]).unwrap();
        let (along, lateral, dir) = road.locate(11.0, 5.0);
        assert!((along - 15.0).abs() < 1e-9 && (lateral + 1.0).abs() < 1e-9 && dir == (0.0, 1.0), "{along} {lateral}");
    }

    #[test]
    fn homography_rejects_the_sky() {
        // Ground = (u, 1/(v - 100)) scaled: w = v - 100, positive below the horizon row 100.
        let h = Homography { h: [[1.0, 0.0, 0.0], [0.0, 0.0, 1000.0], [0.0, 1.0, -100.0]], w_sign: 1.0 };
        assert!(h.apply(5.0, 200.0).is_some());
        assert_eq!(h.apply(5.0, 100.0), None);
        assert_eq!(h.apply(5.0, 50.0), None);
    }
}
