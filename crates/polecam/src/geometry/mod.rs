//! Geometry, the fifth stage: from a box in the image to a position and a speed along the
//! road, the seed paper's method. The calibration file that feeds it lives here too
//! ([`calibration`]), and so does the stage itself ([`Projector`], per-track state).
//!
//! 1. A reference line along the lane centre, in image pixels, parameterised by arc length s
//!    from the camera end ([`ReferenceLine`]; a polyline generalises the paper's straight line).
//! 2. s_t = projection of the box's bottom-centre pixel onto the line.
//! 3. d = f(s) = wᵀφ(s), φ(s) = (1, s, …, s^k), k ≤ 2, coefficients from calibration
//!    ([`DistanceModel`], basis [`DistanceBasis::Polynomial`], the default).
//!    On a flat road seen by a pinhole camera, d = K / (v − v_horizon), so 1/d is *linear* in
//!    the image row and hence in s along a straight reference line; a low camera looking far
//!    along the road compresses 5..70 m into a few hundred rows, where no quadratic in s fits
//!    (the demo's left camera: a quadratic fails beyond 9 m). [`DistanceBasis::Inverse`] fits
//!    1/d = wᵀφ(s) instead: same order, same solver, exact for the pinhole case.
//! 4. v = ½[(d₂−d₁)/(t₂−t₁) + (d₃−d₂)/(t₃−t₂)] over three consecutive observations
//!    ([`SpeedEstimator`]); moving iff |v| > 3 m/s; v > 0 means receding from the camera.
//!
//! This product goes further where the calibration allows ([`ground`]): a homography from the
//! image to the ground plane puts each box in its own lane and measures the distance along the
//! lane-centre line, and a Kalman filter per track ([`estimator`]) replaces the three-point
//! difference by default, with measurement noise from the calibration and plausibility gates.

pub mod calibration;
pub mod estimator;
pub mod far_field;
pub mod ground;
pub mod project;

pub use calibration::Calibration;
pub use estimator::{Estimate, KalmanSettings, RoadKalman, SpeedEstimator, SpeedEstimatorKind, TrackEstimator};
pub use ground::{GroundModel, GroundPoint, Homography, RoadLine};
pub use project::Projector;

use serde::Deserialize;

use crate::validation::Problems;
use v2x::geo::{Polyline, PolylineError};

/// `[geometry]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GeometryConfig {
    /// |v| above this is "moving" (seed paper: 3 m/s).
    pub moving_threshold_mps: f64,
    /// Minimum time between the observations the three-point speed uses. 0 = consecutive
    /// frames, the seed paper's rule exactly.
    pub speed_sample_interval_ms: u64,
    /// `kalman` (default) or `three-point` (the seed paper's estimator).
    pub speed_estimator: SpeedEstimatorKind,
    /// `plane` (the calibration's homography where it has one, default) or `line` (the seed
    /// paper's 1-D model along the reference line, even where a homography exists).
    pub ground_model: GroundModelChoice,
    /// Standard deviation of the box's bottom edge (px): with the ground model's slope at the
    /// box it makes the distance measurement's noise.
    pub bottom_edge_noise_px: f64,
    /// Speed gate (m/s): no estimate beyond it is accepted or sent.
    pub max_speed_mps: f64,
    /// Acceleration gate (m/s²).
    pub max_accel_mps2: f64,
    /// Innovation gate (standard deviations).
    pub innovation_gate_sigma: f64,
    /// White jerk of the constant-acceleration model (square root of its spectral density,
    /// m/s³·√s): how fast the filter lets a vehicle start or stop braking. 2 from
    /// bench/accuracy (3 gave the same speed error but parked demo cars read 1.05 m/s at p95).
    pub jerk_noise_mps3: f64,
    /// A speed is reported (`speed_mps` not null) once its standard deviation is at most this.
    pub converged_speed_sd_mps: f64,
    /// Objects farther than this from the calibration origin are tracked but not reported (not sent, not in
    /// the CPM's sensor range). Default: the calibrated range plus `report_margin_pct`.
    pub max_report_range_m: Option<f64>,
    /// Margin beyond the calibrated range within which objects are still reported (percent).
    pub report_margin_pct: f64,
}

/// `geometry.ground_model`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum GroundModelChoice {
    #[default]
    Plane,
    Line,
}
impl Default for GeometryConfig {
    fn default() -> Self {
        Self {
            moving_threshold_mps: 3.0,
            speed_sample_interval_ms: Default::default(),
            speed_estimator: Default::default(),
            ground_model: Default::default(),
            bottom_edge_noise_px: 1.5,
            max_speed_mps: 70.0,
            max_accel_mps2: 8.0,
            innovation_gate_sigma: 3.5,
            jerk_noise_mps3: 2.0,
            converged_speed_sd_mps: 2.5,
            max_report_range_m: Default::default(),
            report_margin_pct: 10.0,
        }
    }
}

impl GeometryConfig {
    pub fn validate(&self, problems: &mut Problems) {
        problems.require(
            self.moving_threshold_mps >= 0.0,
            "geometry.moving_threshold_mps",
            self.moving_threshold_mps,
            "must not be negative",
        );
        problems.require(
            self.bottom_edge_noise_px > 0.0,
            "geometry.bottom_edge_noise_px",
            self.bottom_edge_noise_px,
            "must be positive",
        );
        problems.require(self.max_speed_mps > 0.0, "geometry.max_speed_mps", self.max_speed_mps, "must be positive");
        problems.require(self.max_accel_mps2 > 0.0, "geometry.max_accel_mps2", self.max_accel_mps2, "must be positive");
        problems.require(
            self.innovation_gate_sigma >= 1.0,
            "geometry.innovation_gate_sigma",
            self.innovation_gate_sigma,
            "must be at least 1",
        );
        problems.require(
            self.jerk_noise_mps3 > 0.0,
            "geometry.jerk_noise_mps3",
            self.jerk_noise_mps3,
            "must be positive",
        );
        problems.require(
            self.converged_speed_sd_mps > 0.0,
            "geometry.converged_speed_sd_mps",
            self.converged_speed_sd_mps,
            "must be positive",
        );
        problems.require(
            self.report_margin_pct >= 0.0,
            "geometry.report_margin_pct",
            self.report_margin_pct,
            "must not be negative",
        );
        if let Some(r) = self.max_report_range_m {
            problems.require(r > 0.0, "geometry.max_report_range_m", r, "must be positive");
        }
    }
}

/// A polyline in image pixels from the camera end (nearest the camera) to the far end.
#[derive(Debug, Clone, PartialEq)]
pub struct ReferenceLine(Polyline);

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GeometryError {
    #[error("reference line needs at least 2 points, got {0}")]
    TooFewPoints(usize),
    #[error("reference line segment {0} has zero length")]
    ZeroLengthSegment(usize),
    #[error("distance polynomial order {0} is above 2")]
    OrderTooHigh(usize),
    #[error("distance polynomial has {got} coefficients, order {order} needs {need}")]
    CoefficientCount { order: usize, got: usize, need: usize },
    #[error("distance polynomial has a non-finite coefficient")]
    NonFinite,
    #[error("valid s-range [{0}, {1}] is empty or not finite")]
    BadRange(f64, f64),
}

impl ReferenceLine {
    pub fn new(points: &[(f64, f64)]) -> Result<Self, GeometryError> {
        Polyline::new(points.to_vec()).map(Self).map_err(|e| match e {
            PolylineError::TooFewPoints(n) => GeometryError::TooFewPoints(n),
            PolylineError::ZeroLengthSegment(i) => GeometryError::ZeroLengthSegment(i),
        })
    }

    pub fn points(&self) -> &[(f64, f64)] {
        self.0.points()
    }

    pub fn length(&self) -> f64 {
        self.0.length()
    }

    /// s of the point on the line closest to pixel (u, v). Beyond the ends, the end segments
    /// are extended, so s < 0 lies behind the camera end and s > length beyond the far end.
    ///
    /// ```
    /// use polecam::geometry::ReferenceLine;
    /// let line = ReferenceLine::new(&[(0.0, 100.0), (0.0, 0.0)]).unwrap();
    /// assert_eq!(line.project(5.0, 40.0), 60.0);
    /// ```
    pub fn project(&self, u: f64, v: f64) -> f64 {
        self.0.foot(u, v).along_m
    }

    /// The pixel at arc length s (clamped to the line).
    pub fn point_at(&self, s: f64) -> (f64, f64) {
        self.0.point_at(s)
    }
}

/// What the polynomial in s gives: the distance itself, or its inverse.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DistanceBasis {
    /// d = Σ wᵢ sⁱ (seed paper).
    #[default]
    Polynomial,
    /// 1/d = Σ wᵢ sⁱ (pinhole over a flat road).
    Inverse,
}

/// d = Σ wᵢ sⁱ (or 1/d = Σ wᵢ sⁱ), order ≤ 2, valid on [s_min, s_max].
#[derive(Debug, Clone, PartialEq)]
pub struct DistanceModel {
    coefficients: Vec<f64>,
    pub basis: DistanceBasis,
    pub s_min: f64,
    pub s_max: f64,
}

impl DistanceModel {
    pub fn new(coefficients: Vec<f64>, order: usize, s_min: f64, s_max: f64) -> Result<Self, GeometryError> {
        if order > 2 {
            return Err(GeometryError::OrderTooHigh(order));
        }
        if coefficients.len() != order + 1 {
            return Err(GeometryError::CoefficientCount { order, got: coefficients.len(), need: order + 1 });
        }
        if coefficients.iter().any(|c| !c.is_finite()) {
            return Err(GeometryError::NonFinite);
        }
        if !(s_min.is_finite() && s_max.is_finite() && s_min < s_max) {
            return Err(GeometryError::BadRange(s_min, s_max));
        }
        Ok(Self { coefficients, basis: DistanceBasis::Polynomial, s_min, s_max })
    }

    pub fn with_basis(mut self, basis: DistanceBasis) -> Self {
        self.basis = basis;
        self
    }

    /// Σ wᵢ sⁱ by Horner's rule.
    fn poly(&self, s: f64) -> f64 {
        self.coefficients.iter().rev().fold(0.0, |acc, w| acc * s + w)
    }

    pub fn order(&self) -> usize {
        self.coefficients.len() - 1
    }

    pub fn coefficients(&self) -> &[f64] {
        &self.coefficients
    }

    /// Distance for s, and whether s lay outside the calibrated range (extrapolated).
    ///
    /// ```
    /// use polecam::geometry::DistanceModel;
    /// let m = DistanceModel::new(vec![2.0, 0.1, 0.001], 2, 0.0, 300.0).unwrap();
    /// assert_eq!(m.distance(100.0), (22.0, false));
    /// assert!(m.distance(400.0).1);
    /// ```
    pub fn distance(&self, s: f64) -> (f64, bool) {
        let outside = s < self.s_min || s > self.s_max;
        match self.basis {
            DistanceBasis::Polynomial => (self.poly(s), outside),
            DistanceBasis::Inverse => {
                let inv = self.poly(s);
                // At or beyond the horizon there is no road distance.
                if inv > 1e-9 {
                    (1.0 / inv, outside)
                } else {
                    (f64::INFINITY, true)
                }
            }
        }
    }

    /// Whether d grows with s over the calibrated range (checked at both ends and, for
    /// order 2, at the vertex if it lies inside).
    pub fn is_increasing(&self) -> bool {
        let w = &self.coefficients;
        let slope =
            |s: f64| w.iter().enumerate().skip(1).map(|(i, c)| i as f64 * c * s.powi(i as i32 - 1)).sum::<f64>();
        let mut probes = vec![self.s_min, self.s_max];
        if w.len() == 3 && w[2] != 0.0 {
            let vertex = -w[1] / (2.0 * w[2]);
            if vertex > self.s_min && vertex < self.s_max {
                probes.push(vertex);
            }
        }
        match self.basis {
            // d' ≥ 0 everywhere on the range: the derivative is linear, so the ends decide.
            DistanceBasis::Polynomial => slope(self.s_min) >= 0.0 && slope(self.s_max) >= 0.0,
            // 1/d must stay positive and fall.
            DistanceBasis::Inverse => {
                probes.iter().all(|&s| self.poly(s) > 0.0) && slope(self.s_min) <= 0.0 && slope(self.s_max) <= 0.0
            }
        }
    }
}

/// Moving iff |v| exceeds the threshold; approaching iff moving towards the camera (v < 0).
pub fn motion_flags(speed_mps: Option<f64>, threshold_mps: f64) -> (bool, bool) {
    match speed_mps {
        Some(v) if v.abs() > threshold_mps => (true, v < 0.0),
        _ => (false, false),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polyline_projection_and_extension() {
        let line = ReferenceLine::new(&[(100.0, 300.0), (100.0, 200.0), (200.0, 100.0)]).unwrap();
        assert!((line.length() - (100.0 + 2f64.sqrt() * 100.0)).abs() < 1e-9);
        assert!((line.project(110.0, 250.0) - 50.0).abs() < 1e-9);
        // Behind the camera end: negative s on the extended first segment.
        assert!((line.project(100.0, 320.0) + 20.0).abs() < 1e-9);
        // On the second segment.
        let s = line.project(150.0, 150.0);
        assert!((s - (100.0 + 2f64.sqrt() * 50.0)).abs() < 1e-9, "{s}");
        let p = line.point_at(s);
        assert!((p.0 - 150.0).abs() < 1e-9 && (p.1 - 150.0).abs() < 1e-9);
        assert_eq!(ReferenceLine::new(&[(1.0, 1.0)]), Err(GeometryError::TooFewPoints(1)));
        assert_eq!(ReferenceLine::new(&[(1.0, 1.0), (1.0, 1.0)]), Err(GeometryError::ZeroLengthSegment(0)));
    }

    #[test]
    fn polynomial_distance_orders_and_errors() {
        let lin = DistanceModel::new(vec![5.0, 0.2], 1, 0.0, 100.0).unwrap();
        assert_eq!(lin.distance(50.0), (15.0, false));
        assert!(lin.distance(-1.0).1);
        assert_eq!(DistanceModel::new(vec![1.0; 4], 3, 0.0, 1.0), Err(GeometryError::OrderTooHigh(3)));
        assert!(matches!(DistanceModel::new(vec![1.0], 2, 0.0, 1.0), Err(GeometryError::CoefficientCount { .. })));
        assert_eq!(DistanceModel::new(vec![1.0, 2.0], 1, 5.0, 5.0), Err(GeometryError::BadRange(5.0, 5.0)));
    }

    #[test]
    fn inverse_basis_is_exact_for_a_pinhole_road() {
        // d = 968 / (v - 92) with v = 352 - s on a vertical line: 1/d = (260 - s) / 968.
        let m = DistanceModel::new(vec![260.0 / 968.0, -1.0 / 968.0], 1, 0.0, 234.0)
            .unwrap()
            .with_basis(DistanceBasis::Inverse);
        for s in [0.0, 100.0, 200.0, 230.0] {
            let (d, ex) = m.distance(s);
            assert!((d - 968.0 / (260.0 - s)).abs() < 1e-9 && !ex);
        }
        assert!(m.is_increasing());
        assert_eq!(m.distance(261.0), (f64::INFINITY, true));
        let poly = DistanceModel::new(vec![1.0, -0.1, 0.001], 2, 0.0, 100.0).unwrap();
        assert!(!poly.is_increasing());
    }

    #[test]
    fn motion_threshold() {
        assert_eq!(motion_flags(Some(-11.0), 3.0), (true, true));
        assert_eq!(motion_flags(Some(2.9), 3.0), (false, false));
        assert_eq!(motion_flags(Some(3.5), 3.0), (true, false));
        assert_eq!(motion_flags(None, 3.0), (false, false));
    }
}
