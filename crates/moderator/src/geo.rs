//! The main road's reference line in the robot's local East/North plane. The plane itself and
//! every geodesic computation come from [`v2x::geo`], the workspace's one geodesy.

pub use v2x::geo::LocalFrame;

/// The main road's centre line as a polyline in local metres, parameterised by arc length.
#[derive(Debug, Clone, PartialEq)]
pub struct RoadLine {
    points: Vec<(f64, f64)>,
    cumulative: Vec<f64>,
}

/// A point's place relative to the road line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OnRoad {
    /// Arc length along the line (m), extended beyond both ends.
    pub along_m: f64,
    /// Signed distance from the line (m), positive to the left of the direction of travel.
    pub lateral_m: f64,
    /// Unit direction of the line there (east, north).
    pub direction: (f64, f64),
}

impl RoadLine {
    pub fn new(points: Vec<(f64, f64)>) -> Result<Self, String> {
        if points.len() < 2 {
            return Err(format!("road line needs at least 2 points, got {}", points.len()));
        }
        let mut cumulative = vec![0.0];
        for (i, w) in points.windows(2).enumerate() {
            let l = ((w[1].0 - w[0].0).powi(2) + (w[1].1 - w[0].1).powi(2)).sqrt();
            if !(l > 0.01) {
                return Err(format!("road line segment {i} has zero length"));
            }
            cumulative.push(cumulative[i] + l);
        }
        Ok(Self { points, cumulative })
    }

    pub fn length(&self) -> f64 {
        *self.cumulative.last().unwrap_or(&0.0)
    }

    pub fn project(&self, e: f64, n: f64) -> OnRoad {
        let last = self.points.len() - 2;
        let mut best: Option<(f64, OnRoad)> = None;
        for i in 0..=last {
            let (a, b) = (self.points[i], self.points[i + 1]);
            let (dx, dy) = (b.0 - a.0, b.1 - a.1);
            let len = (dx * dx + dy * dy).sqrt();
            let (ux, uy) = (dx / len, dy / len);
            let mut t = (e - a.0) * ux + (n - a.1) * uy;
            if i > 0 {
                t = t.max(0.0);
            }
            if i < last {
                t = t.min(len);
            }
            let (px, py) = (a.0 + t * ux, a.1 + t * uy);
            let d2 = (e - px).powi(2) + (n - py).powi(2);
            let lateral = ux * (n - a.1) - uy * (e - a.0);
            let cand = OnRoad { along_m: self.cumulative[i] + t, lateral_m: lateral, direction: (ux, uy) };
            if best.as_ref().is_none_or(|(bd, _)| d2 < *bd) {
                best = Some((d2, cand));
            }
        }
        best.expect("at least one segment").1
    }

    /// The local point at arc length s (clamped to the line).
    pub fn point_at(&self, s: f64) -> (f64, f64) {
        let s = s.clamp(0.0, self.length());
        for i in 0..self.points.len() - 1 {
            if s <= self.cumulative[i + 1] {
                let t = (s - self.cumulative[i]) / (self.cumulative[i + 1] - self.cumulative[i]);
                let (a, b) = (self.points[i], self.points[i + 1]);
                return (a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1));
            }
        }
        *self.points.last().expect("points")
    }

    /// Heading (degrees clockwise from North) of the line at arc length s.
    pub fn heading_at(&self, s: f64) -> f64 {
        let i = self.cumulative.iter().position(|&c| c > s).map_or(self.points.len() - 2, |i| i.saturating_sub(1).min(self.points.len() - 2));
        let (a, b) = (self.points[i], self.points[i + 1]);
        (b.0 - a.0).atan2(b.1 - a.1).to_degrees().rem_euclid(360.0)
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
