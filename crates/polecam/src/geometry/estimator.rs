//! Per-track state estimation along the road: the default constant-acceleration Kalman filter
//! ([`RoadKalman`]) and the seed paper's three-point difference ([`SpeedEstimator`]), behind one
//! face ([`TrackEstimator`]) chosen by `geometry.speed_estimator`.
//!
//! The filter's state is (d, v, a): the along-road distance of the vehicle's ground contact
//! point, its signed speed (positive when receding) and its acceleration. Its measurement noise is not a constant: it
//! comes from the calibration at the box's own pixel — the slope ∂d/∂v of the ground model at the
//! box's bottom row times the pixel noise of the bottom edge, plus the calibration's residual
//! RMSE — so the uncertainty grows with range the way perspective makes it grow (at 40 m on a
//! 2.5 m high camera one pixel is already 1.6 m). Physical plausibility is enforced three ways:
//! a Mahalanobis gate on the innovation, a speed gate and an acceleration gate; a rejected
//! measurement is counted and never reaches the estimate that goes on the air.

use nalgebra::{Matrix3, Vector3};

use super::GeometryConfig;
pub use crate::types::Travel;

/// `geometry.speed_estimator`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum SpeedEstimatorKind {
    /// The seed paper's v = ½[(d₂−d₁)/(t₂−t₁) + (d₃−d₂)/(t₃−t₂)] on raw distances.
    ThreePoint,
    /// Constant-acceleration Kalman filter with gates (the default).
    #[default]
    Kalman,
}

/// The filter's settings, from `[geometry]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KalmanSettings {
    pub max_speed_mps: f64,
    pub max_accel_mps2: f64,
    /// Innovation gate in standard deviations (1 degree of freedom).
    pub gate_sigma: f64,
    /// Spectral density's square root of the white jerk the constant-acceleration model
    /// allows (m/s³·√s).
    pub jerk_noise: f64,
    /// A speed is reported once its standard deviation is at or below this.
    pub converged_speed_sd_mps: f64,
    /// After this many rejections in a row the filter restarts from the measurement (the box
    /// has really moved: an occlusion ended, or the tracker handed the id to another vehicle).
    pub restart_after_rejections: u32,
}

impl KalmanSettings {
    pub fn from_config(cfg: &GeometryConfig) -> Self {
        Self {
            max_speed_mps: cfg.max_speed_mps,
            max_accel_mps2: cfg.max_accel_mps2,
            gate_sigma: cfg.innovation_gate_sigma,
            jerk_noise: cfg.jerk_noise_mps3,
            converged_speed_sd_mps: cfg.converged_speed_sd_mps,
            restart_after_rejections: 3,
        }
    }
}

/// What an estimator says about a track after its latest observation.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Estimate {
    /// Along-road distance of the contact point (m) and its standard deviation.
    pub distance_m: f64,
    pub distance_sd_m: f64,
    /// Signed speed (m/s, positive when receding); `None` until the estimate has converged.
    pub speed_mps: Option<f64>,
    /// Its standard deviation; `None` when the estimator has none (three-point).
    pub speed_sd_mps: Option<f64>,
    /// The direction of travel along the road, as soon as the filter knows it at 95 %.
    pub travel: Option<Travel>,
}

/// Why a measurement was kept off the estimate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    /// The innovation lay outside the gate.
    Innovation,
    /// Taking it would have put the speed above the speed gate.
    Speed,
    /// Taking it would have needed more than the acceleration gate.
    Acceleration,
}

/// Kalman filter on (d, v, a) — distance, speed and acceleration along the road — with a
/// white-jerk process (the constant-acceleration model), time in integer microseconds of the
/// stream. Braking and accelerating are followed without the lag a constant-velocity model has
/// (which read a car braking at 3.4 m/s² up to 3 m/s fast in bench/accuracy).
#[derive(Debug, Clone)]
pub struct RoadKalman {
    x: Vector3<f64>,
    p: Matrix3<f64>,
    last_us: i64,
    updates: u32,
    rejections_in_row: u32,
    pub rejected: u64,
    pub restarts: u64,
}

impl RoadKalman {
    /// A filter started at one measurement: speed and acceleration unknown, with priors as wide
    /// as the gates allow (any plausible speed, any plausible acceleration).
    pub fn start(t_us: i64, z_m: f64, sd_m: f64, s: &KalmanSettings) -> Self {
        let (v_sd, a_sd) = (s.max_speed_mps / 2.0, s.max_accel_mps2 / 2.0);
        Self {
            x: Vector3::new(z_m, 0.0, 0.0),
            p: Matrix3::from_diagonal(&Vector3::new(sd_m * sd_m, v_sd * v_sd, a_sd * a_sd)),
            last_us: t_us,
            updates: 1,
            rejections_in_row: 0,
            rejected: 0,
            restarts: 0,
        }
    }

    /// State and covariance predicted `dt` seconds on: F = [[1, dt, dt²/2], [0, 1, dt], [0, 0, 1]],
    /// Q = q [[dt⁵/20, dt⁴/8, dt³/6], [dt⁴/8, dt³/3, dt²/2], [dt³/6, dt²/2, dt]] for white jerk of
    /// spectral density q (Bar-Shalom, Li & Kirubarajan, Estimation with Applications to
    /// Tracking and Navigation, §6.2.3).
    fn predicted(&self, dt: f64, s: &KalmanSettings) -> (Vector3<f64>, Matrix3<f64>) {
        let f = Matrix3::new(1.0, dt, dt * dt / 2.0, 0.0, 1.0, dt, 0.0, 0.0, 1.0);
        let q = s.jerk_noise * s.jerk_noise;
        let (d2, d3, d4, d5) = (dt * dt, dt.powi(3), dt.powi(4), dt.powi(5));
        let qm = Matrix3::new(d5 / 20.0, d4 / 8.0, d3 / 6.0, d4 / 8.0, d3 / 3.0, d2 / 2.0, d3 / 6.0, d2 / 2.0, dt) * q;
        (f * self.x, f * self.p * f.transpose() + qm)
    }

    /// One measurement z (m) with standard deviation `sd_m` at stream time `t_us`. A time at or
    /// before the last one is ignored (a repeated frame).
    pub fn observe(&mut self, t_us: i64, z_m: f64, sd_m: f64, s: &KalmanSettings) -> Result<(), Rejection> {
        if t_us <= self.last_us || !z_m.is_finite() || !(sd_m > 0.0) {
            return Ok(());
        }
        let dt = (t_us - self.last_us) as f64 * 1e-6;
        let (xp, pp) = self.predicted(dt, s);
        // Update with H = [1, 0, 0].
        let innovation = z_m - xp[0];
        let s_var = pp[(0, 0)] + sd_m * sd_m;
        let verdict = if innovation * innovation > s.gate_sigma * s.gate_sigma * s_var {
            Err(Rejection::Innovation)
        } else {
            let k = pp.column(0) / s_var;
            let x_new = xp + k * innovation;
            let p_new = pp - k * pp.row(0);
            let a_sd = p_new[(2, 2)].max(0.0).sqrt();
            if x_new[1].abs() > s.max_speed_mps {
                Err(Rejection::Speed)
            } else if self.converged(s) && x_new[2].abs() > s.max_accel_mps2 + s.gate_sigma * a_sd {
                // More than the acceleration gate, even allowing for the estimate's own spread.
                Err(Rejection::Acceleration)
            } else {
                self.x = x_new;
                self.p = (p_new + p_new.transpose()) * 0.5;
                Ok(())
            }
        };
        self.last_us = t_us;
        match verdict {
            Ok(()) => {
                self.updates += 1;
                self.rejections_in_row = 0;
            }
            Err(_) => {
                // The prediction stands: the state moves on, its covariance grows.
                self.x = xp;
                self.p = pp;
                self.rejected += 1;
                self.rejections_in_row += 1;
                if self.rejections_in_row >= s.restart_after_rejections {
                    let (rejected, restarts) = (self.rejected, self.restarts + 1);
                    *self = Self::start(t_us, z_m, sd_m, s);
                    (self.rejected, self.restarts) = (rejected, restarts);
                }
            }
        }
        verdict
    }

    fn converged(&self, s: &KalmanSettings) -> bool {
        self.updates >= 3 && self.p[(1, 1)].sqrt() <= s.converged_speed_sd_mps
    }

    /// The estimate predicted to stream time `t_us` (a frame without a measurement: the box was
    /// cut by the frame, or the track coasts), without changing the filter.
    pub fn estimate_at(&self, t_us: i64, s: &KalmanSettings) -> Estimate {
        let dt = (t_us - self.last_us).max(0) as f64 * 1e-6;
        let (x, p) = if dt > 0.0 { self.predicted(dt, s) } else { (self.x, self.p) };
        let converged = self.converged(s);
        Estimate {
            distance_m: x[0],
            distance_sd_m: p[(0, 0)].max(0.0).sqrt(),
            speed_mps: converged.then_some(x[1]),
            speed_sd_mps: converged.then(|| p[(1, 1)].max(0.0).sqrt()),
            travel: {
                let sd = p[(1, 1)].max(0.0).sqrt();
                (self.updates >= 3 && x[1].abs() > crate::types::Z95 * sd)
                    .then_some(Travel { speed_mps: x[1], speed_sd_mps: sd })
            },
        }
    }

    pub fn estimate(&self, s: &KalmanSettings) -> Estimate {
        self.estimate_at(self.last_us, s)
    }
}

/// The three-point speed of the seed paper, over the last three kept observations of a track.
#[derive(Debug, Clone, Default)]
pub struct SpeedEstimator {
    /// (stream µs, distance) of up to three observations, oldest first.
    samples: [(i64, f64); 3],
    len: usize,
    min_interval_us: i64,
}

impl SpeedEstimator {
    pub fn new(min_interval_us: i64) -> Self {
        Self { min_interval_us, ..Default::default() }
    }

    /// Adds an observation at stream time `t_us` and returns the speed once three observations
    /// exist. Observations closer than the minimum interval to the last kept one are skipped
    /// (the interval is 0 by default: every frame counts). Times are integers, so a 200 ms
    /// interval on a 25 fps recording keeps every fifth frame on every run.
    ///
    /// ```
    /// use polecam::geometry::SpeedEstimator;
    /// let mut s = SpeedEstimator::new(0);
    /// assert_eq!(s.observe(0, 10.0), None);
    /// assert_eq!(s.observe(500_000, 15.0), None);
    /// assert_eq!(s.observe(1_000_000, 19.0), Some(9.0)); // ½(10 + 8)
    /// ```
    pub fn observe(&mut self, t_us: i64, d_m: f64) -> Option<f64> {
        if self.len > 0 {
            let last = self.samples[self.len - 1].0;
            if t_us <= last || t_us - last < self.min_interval_us {
                return self.speed();
            }
        }
        if self.len == 3 {
            self.samples.rotate_left(1);
            self.len = 2;
        }
        self.samples[self.len] = (t_us, d_m);
        self.len += 1;
        self.speed()
    }

    pub fn speed(&self) -> Option<f64> {
        if self.len < 3 {
            return None;
        }
        let [(t1, d1), (t2, d2), (t3, d3)] = self.samples;
        let s = |a: i64, b: i64| (b - a) as f64 * 1e-6;
        let v = 0.5 * ((d2 - d1) / s(t1, t2) + (d3 - d2) / s(t2, t3));
        v.is_finite().then_some(v)
    }
}

/// One track's estimator, of the configured kind.
#[derive(Debug, Clone)]
pub enum TrackEstimator {
    ThreePoint { speed: SpeedEstimator, last: (f64, f64) },
    Kalman(RoadKalman),
}

impl TrackEstimator {
    pub fn start(
        kind: SpeedEstimatorKind,
        min_interval_us: i64,
        t_us: i64,
        z_m: f64,
        sd_m: f64,
        s: &KalmanSettings,
    ) -> Self {
        match kind {
            SpeedEstimatorKind::ThreePoint => {
                let mut speed = SpeedEstimator::new(min_interval_us);
                speed.observe(t_us, z_m);
                Self::ThreePoint { speed, last: (z_m, sd_m) }
            }
            SpeedEstimatorKind::Kalman => Self::Kalman(RoadKalman::start(t_us, z_m, sd_m, s)),
        }
    }

    pub fn observe(&mut self, t_us: i64, z_m: f64, sd_m: f64, s: &KalmanSettings) -> Result<(), Rejection> {
        match self {
            Self::ThreePoint { speed, last } => {
                speed.observe(t_us, z_m);
                *last = (z_m, sd_m);
                Ok(())
            }
            Self::Kalman(k) => k.observe(t_us, z_m, sd_m, s),
        }
    }

    /// The estimate at stream time `t_us` (the Kalman filter predicts to it; the three-point
    /// estimator has only its last observation).
    pub fn estimate_at(&self, t_us: i64, s: &KalmanSettings) -> Estimate {
        match self {
            Self::ThreePoint { speed, last } => Estimate {
                distance_m: last.0,
                distance_sd_m: last.1,
                speed_mps: speed.speed(),
                speed_sd_mps: None,
                travel: None,
            },
            Self::Kalman(k) => k.estimate_at(t_us, s),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings() -> KalmanSettings {
        KalmanSettings::from_config(&GeometryConfig::default())
    }

    /// Deterministic noise, roughly uniform in [-a, a].
    fn noise(i: usize, a: f64) -> f64 {
        let x = ((i as f64 * 12.9898).sin() * 43_758.545).rem_euclid(1.0);
        (x * 2.0 - 1.0) * a
    }

    #[test]
    fn kalman_follows_a_constant_speed_and_reports_it_only_once_converged() {
        let s = settings();
        let mut k = RoadKalman::start(0, 60.0, 1.0, &s);
        assert_eq!(k.estimate(&s).speed_mps, None);
        let mut first_speed_at = None;
        for i in 1..=50 {
            let t = i as i64 * 40_000;
            let truth = 60.0 - 15.0 * t as f64 * 1e-6;
            k.observe(t, truth + noise(i, 1.0), 1.0, &s).unwrap();
            if first_speed_at.is_none() && k.estimate(&s).speed_mps.is_some() {
                first_speed_at = Some(i);
            }
        }
        let e = k.estimate(&s);
        let v = e.speed_mps.unwrap();
        assert!((v + 15.0).abs() < 1.0, "{v}");
        assert!(e.speed_sd_mps.unwrap() < 1.5 && e.distance_sd_m < 1.0, "{e:?}");
        assert!(first_speed_at.unwrap() > 3, "a speed before three updates is not an estimate");
    }

    #[test]
    fn the_direction_of_travel_is_known_long_before_the_speed() {
        // An approaching car at 15 m/s, 1 m of noise at 25 fps: its sign is clear within a
        // few frames, its speed converges much later; a parked car never gets a direction.
        let s = settings();
        let (mut moving, mut parked) = (RoadKalman::start(0, 60.0, 1.0, &s), RoadKalman::start(0, 30.0, 1.0, &s));
        let (mut travel_at, mut speed_at) = (None, None);
        for i in 1..=50 {
            let t = i as i64 * 40_000;
            moving.observe(t, 60.0 - 15.0 * t as f64 * 1e-6 + noise(i, 1.0), 1.0, &s).unwrap();
            parked.observe(t, 30.0 + noise(i + 7, 1.0), 1.0, &s).unwrap();
            let e = moving.estimate(&s);
            if let Some(tr) = e.travel {
                assert!(tr.speed_mps < 0.0, "frame {i}: {tr:?} says receding");
                travel_at.get_or_insert(i);
            }
            if e.speed_mps.is_some() {
                speed_at.get_or_insert(i);
            }
            assert_eq!(parked.estimate(&s).travel, None, "frame {i}: a parked car has no direction");
        }
        let (travel_at, speed_at) = (travel_at.expect("direction known"), speed_at.expect("speed converged"));
        assert!(travel_at >= 3 && travel_at < speed_at, "direction at frame {travel_at}, speed at {speed_at}");
    }

    #[test]
    fn a_far_field_jump_is_rejected_and_never_makes_an_implausible_speed() {
        // The demo's failure: a car at the far end whose extrapolated distance falls from 188 m
        // to 100 m within 0.4 s.
        let s = settings();
        let mut k = RoadKalman::start(0, 188.0, 8.0, &s);
        let mut worst: f64 = 0.0;
        for i in 1..=10 {
            let z = 188.0 - 88.0 * (i as f64 / 10.0);
            let _ = k.observe(i * 40_000, z, 8.0, &s);
            if let Some(v) = k.estimate(&s).speed_mps {
                worst = worst.max(v.abs());
            }
        }
        assert!(worst <= s.max_speed_mps, "{worst}");
        assert!(k.rejected > 0);
    }

    #[test]
    fn braking_within_the_acceleration_gate_is_followed() {
        let s = settings();
        let mut k = RoadKalman::start(0, 80.0, 0.5, &s);
        let (mut d, mut v) = (80.0, -20.0);
        let mut worst_lag: f64 = 0.0;
        for i in 1..=160 {
            let t = i as i64 * 40_000;
            if i > 40 {
                v = (v + 6.0 * 0.04f64).min(0.0); // braking at 6 m/s² to a stop (frame 124)
            }
            d += v * 0.04;
            k.observe(t, d + noise(i, 0.3), 0.5, &s).unwrap_or_else(|r| panic!("frame {i}: {r:?}"));
            if let Some(e) = k.estimate(&s).speed_mps {
                worst_lag = worst_lag.max((e - v).abs());
            }
        }
        let e = k.estimate(&s);
        assert!(e.speed_mps.unwrap().abs() < 1.0, "{e:?}");
        assert!(worst_lag < 4.0, "{worst_lag}");
    }

    #[test]
    fn three_point_speed() {
        let mut s = SpeedEstimator::new(0);
        for (t, d) in [(0, 50.0), (100_000, 49.0), (200_000, 47.8)] {
            s.observe(t, d);
        }
        let v = s.speed().unwrap();
        assert!((v - (-11.0)).abs() < 1e-9, "{v}"); // ½(-10 + -12)
                                                    // A repeated timestamp is ignored rather than dividing by zero.
        assert_eq!(s.observe(200_000, 47.0), Some(v));
        assert!(s.observe(300_000, 46.8).is_some());
    }

    #[test]
    fn min_interval_is_integer_exact() {
        // 25 fps: frames every 40 000 µs; a 200 ms interval keeps every fifth frame, exactly.
        let mut s = SpeedEstimator::new(200_000);
        for i in 0..11 {
            s.observe(i * 40_000, i as f64);
        }
        // Kept: frames 0, 5, 10 → speed 1 m per 40 ms = 25 m/s.
        assert!((s.speed().unwrap() - 25.0).abs() < 1e-9);
    }
}
