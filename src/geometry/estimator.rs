//! Per-track state estimation along the road: the default constant-velocity Kalman filter
//! ([`RoadKalman`]) and the seed paper's three-point difference ([`SpeedEstimator`]), behind one
//! face ([`TrackEstimator`]) chosen by `geometry.speed_estimator`.
//!
//! The filter's state is (d, v): the along-road distance of the vehicle's ground contact point
//! and its signed speed (positive when receding). Its measurement noise is not a constant: it
//! comes from the calibration at the box's own pixel — the slope ∂d/∂v of the ground model at the
//! box's bottom row times the pixel noise of the bottom edge, plus the calibration's residual
//! RMSE — so the uncertainty grows with range the way perspective makes it grow (at 40 m on a
//! 2.5 m high camera one pixel is already 1.6 m). Physical plausibility is enforced three ways:
//! a Mahalanobis gate on the innovation, a speed gate and an acceleration gate; a rejected
//! measurement is counted and never reaches the estimate that goes on the air.

use super::GeometryConfig;

/// `geometry.speed_estimator`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum SpeedEstimatorKind {
    /// The seed paper's v = ½[(d₂−d₁)/(t₂−t₁) + (d₃−d₂)/(t₃−t₂)] on raw distances.
    ThreePoint,
    /// Constant-velocity Kalman filter with gates (the default).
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
    /// Standard deviation of the white acceleration the constant-velocity model allows.
    pub accel_noise_mps2: f64,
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
            accel_noise_mps2: cfg.accel_noise_mps2,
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

/// Constant-velocity Kalman filter on (d, v), time in integer microseconds of the stream.
#[derive(Debug, Clone)]
pub struct RoadKalman {
    x: [f64; 2],
    p: [[f64; 2]; 2],
    last_us: i64,
    updates: u32,
    rejections_in_row: u32,
    /// (time, speed, speed variance) kept about every 0.5 s, for the acceleration gate: the
    /// older of the two is 0.5–1 s old.
    speed_refs: [(i64, f64, f64); 2],
    pub rejected: u64,
    pub restarts: u64,
}

const SPEED_REF_INTERVAL_US: i64 = 500_000;

impl RoadKalman {
    /// A filter started at one measurement: speed unknown, with a prior as wide as the speed
    /// gate allows (any plausible speed).
    pub fn start(t_us: i64, z_m: f64, sd_m: f64, s: &KalmanSettings) -> Self {
        let prior_v_sd = s.max_speed_mps / 2.0;
        Self {
            x: [z_m, 0.0],
            p: [[sd_m * sd_m, 0.0], [0.0, prior_v_sd * prior_v_sd]],
            last_us: t_us,
            updates: 1,
            rejections_in_row: 0,
            speed_refs: [(t_us, 0.0, prior_v_sd * prior_v_sd); 2],
            rejected: 0,
            restarts: 0,
        }
    }

    /// One measurement z (m) with standard deviation `sd_m` at stream time `t_us`. A time at or
    /// before the last one is ignored (a repeated frame).
    pub fn observe(&mut self, t_us: i64, z_m: f64, sd_m: f64, s: &KalmanSettings) -> Result<(), Rejection> {
        if t_us <= self.last_us || !z_m.is_finite() || !(sd_m > 0.0) {
            return Ok(());
        }
        let dt = (t_us - self.last_us) as f64 * 1e-6;
        // Predict: F = [[1, dt], [0, 1]], Q = σa² [[dt⁴/4, dt³/2], [dt³/2, dt²]] (white
        // acceleration, Bar-Shalom et al., Estimation with Applications to Tracking, §6.3.2).
        let [d, v] = self.x;
        let xp = [d + v * dt, v];
        let q = s.accel_noise_mps2 * s.accel_noise_mps2;
        let p = self.p;
        let p00 = p[0][0] + dt * (p[1][0] + p[0][1]) + dt * dt * p[1][1] + q * dt.powi(4) / 4.0;
        let p01 = p[0][1] + dt * p[1][1] + q * dt.powi(3) / 2.0;
        let p11 = p[1][1] + q * dt * dt;
        // Update with H = [1, 0].
        let r = sd_m * sd_m;
        let innovation = z_m - xp[0];
        let s_var = p00 + r;
        let verdict = if innovation * innovation > s.gate_sigma * s.gate_sigma * s_var {
            Err(Rejection::Innovation)
        } else {
            let (k0, k1) = (p00 / s_var, p01 / s_var);
            let x_new = [xp[0] + k0 * innovation, xp[1] + k1 * innovation];
            let p_new = [[(1.0 - k0) * p00, (1.0 - k0) * p01], [(1.0 - k0) * p01, p11 - k1 * p01]];
            let (t_ref, v_ref, var_ref) = self.speed_refs[0];
            let ref_dt = (t_us - t_ref) as f64 * 1e-6;
            if x_new[1].abs() > s.max_speed_mps {
                Err(Rejection::Speed)
            } else if self.converged(s)
                && ref_dt > 0.0
                && (x_new[1] - v_ref).abs() > s.max_accel_mps2 * ref_dt + s.gate_sigma * (p_new[1][1] + var_ref).sqrt()
            {
                Err(Rejection::Acceleration)
            } else {
                self.x = x_new;
                self.p = p_new;
                Ok(())
            }
        };
        self.last_us = t_us;
        match verdict {
            Ok(()) => {
                self.updates += 1;
                self.rejections_in_row = 0;
                if t_us - self.speed_refs[1].0 >= SPEED_REF_INTERVAL_US {
                    self.speed_refs = [self.speed_refs[1], (t_us, self.x[1], self.p[1][1])];
                }
            }
            Err(_) => {
                // The prediction stands: the state moves on at its speed, its covariance grows.
                self.x = xp;
                self.p = [[p00, p01], [p01, p11]];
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
        self.updates >= 3 && self.p[1][1].sqrt() <= s.converged_speed_sd_mps
    }

    /// The estimate predicted to stream time `t_us` (a frame without a measurement: the box was
    /// cut by the frame, or the track coasts), without changing the filter.
    pub fn estimate_at(&self, t_us: i64, s: &KalmanSettings) -> Estimate {
        let dt = (t_us - self.last_us).max(0) as f64 * 1e-6;
        let q = s.accel_noise_mps2 * s.accel_noise_mps2;
        let p = self.p;
        let p00 = p[0][0] + 2.0 * dt * p[0][1] + dt * dt * p[1][1] + q * dt.powi(4) / 4.0;
        let p11 = p[1][1] + q * dt * dt;
        let converged = self.converged(s);
        Estimate {
            distance_m: self.x[0] + self.x[1] * dt,
            distance_sd_m: p00.max(0.0).sqrt(),
            speed_mps: converged.then_some(self.x[1]),
            speed_sd_mps: converged.then(|| p11.max(0.0).sqrt()),
        }
    }

    pub fn estimate(&self, s: &KalmanSettings) -> Estimate {
        let converged = self.converged(s);
        Estimate {
            distance_m: self.x[0],
            distance_sd_m: self.p[0][0].max(0.0).sqrt(),
            speed_mps: converged.then_some(self.x[1]),
            speed_sd_mps: converged.then(|| self.p[1][1].max(0.0).sqrt()),
        }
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
    pub fn start(kind: SpeedEstimatorKind, min_interval_us: i64, t_us: i64, z_m: f64, sd_m: f64, s: &KalmanSettings) -> Self {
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
            Self::ThreePoint { speed, last } => {
                Estimate { distance_m: last.0, distance_sd_m: last.1, speed_mps: speed.speed(), speed_sd_mps: None }
            }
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
