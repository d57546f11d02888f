//! The robot's own track of each object a pole reports: a constant-acceleration Kalman filter
//! on the road line (state: along-road position, signed speed and acceleration).
//!
//! Why the robot tracks what the pole already tracked: the CDD cannot carry the pole's speed
//! interval once it is wider than 1.25 m/s (SpeedConfidence 126 = "out of range", which the
//! robot must read as unbounded), and a new track's first reports carry no speed at all. The
//! positions still come with their confidences (CoordinateConfidence reaches 40.95 m), so the
//! speed and a bound on it follow from the successive positions — the Wiener-process
//! acceleration model (Bar-Shalom, Li & Kirubarajan, *Estimation with Applications to Tracking
//! and Navigation*, §6.3.3) — fused with the stated velocity where the sender bounded it. A
//! constant-velocity model was tried first: it lagged a car accelerating at 2.8 m/s² by 6 m/s
//! after 3 s, outside its own interval, and the campaign caught the robot passing into it.
//!
//! The pole's stated velocity comes out of its own filter over the same detections, so it is
//! not independent of the positions; its variance is doubled before fusion so that the two
//! together are never surer than either alone would allow (a conservative bound on the
//! correlation, not an estimate of it).

use std::time::Instant;

use nalgebra::{Matrix3, RowVector3, Vector3};

/// The 95 % interval of a normal error is ±1.96 σ.
const Z95: f64 = 1.96;
/// The 99 % quantile of χ² with one degree of freedom.
const NIS_99: f64 = 6.63;

/// What a track's filter assumes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackParams {
    /// Standard deviation of the white-noise jerk (m/s³).
    pub jerk_sd_mps3: f64,
    /// The prior standard deviation of a new track's acceleration (m/s²): half the class's
    /// largest, so that the prior's 95 % spans it.
    pub initial_accel_sd_mps2: f64,
    /// The speed standard deviation of a track whose first report has no bounded speed: wide
    /// enough for the fastest traffic the site sees (m/s).
    pub initial_speed_sd_mps: f64,
}

/// One object's filter, at the instant of its last measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct RoadTrack {
    x: Vector3<f64>,
    p: Matrix3<f64>,
    /// The instant of its first measurement.
    pub born: Instant,
    pub measured: Instant,
    /// Its first position and that position's 95 % half-width.
    born_x: (f64, f64),
    /// Position measurements taken (a speed from positions needs two).
    pub updates: u32,
    /// A bounded speed was fused.
    speed_bounded: bool,
}

impl RoadTrack {
    /// A track from its first report: position with its 95 % half-width, and the stated speed
    /// and its half-width when the sender bounded it.
    pub fn new(x_m: f64, x_conf_m: f64, v: Option<(f64, f64)>, measured: Instant, p: &TrackParams) -> Self {
        let x_sd = x_conf_m / Z95;
        let (v0, v_sd) = match v {
            Some((v, conf)) if conf.is_finite() => (v, (conf / Z95) * std::f64::consts::SQRT_2),
            Some((v, _)) => (v, p.initial_speed_sd_mps),
            None => (0.0, p.initial_speed_sd_mps),
        };
        let speed_bounded = v.is_some_and(|(_, c)| c.is_finite());
        let a_sd = p.initial_accel_sd_mps2;
        Self {
            x: Vector3::new(x_m, v0, 0.0),
            p: Matrix3::from_diagonal(&Vector3::new(x_sd * x_sd, v_sd * v_sd, a_sd * a_sd)),
            born: measured,
            born_x: (x_m, x_conf_m),
            measured,
            updates: 1,
            speed_bounded,
        }
    }

    /// Carries the state to `at` (a later measurement instant); earlier instants are ignored.
    pub fn predict_to(&mut self, at: Instant, p: &TrackParams) {
        let dt = at.saturating_duration_since(self.measured).as_secs_f64();
        if dt <= 0.0 {
            return;
        }
        let f = Matrix3::new(1.0, dt, 0.5 * dt * dt, 0.0, 1.0, dt, 0.0, 0.0, 1.0);
        let q = p.jerk_sd_mps3 * p.jerk_sd_mps3;
        #[rustfmt::skip]
        let qm = Matrix3::new(
            dt.powi(5) / 20.0, dt.powi(4) / 8.0, dt.powi(3) / 6.0,
            dt.powi(4) / 8.0, dt.powi(3) / 3.0, dt * dt / 2.0,
            dt.powi(3) / 6.0, dt * dt / 2.0, dt,
        ) * q;
        self.x = f * self.x;
        self.p = f * self.p * f.transpose() + qm;
        self.measured = at;
    }

    /// Where the track expects the object at `at`, and the 95 % half-width of that.
    pub fn predicted(&self, at: Instant, p: &TrackParams) -> (f64, f64) {
        self.predicted_state(at, p).0
    }

    /// Position and speed the track expects at `at`, each with its 95 % half-width.
    pub fn predicted_state(&self, at: Instant, p: &TrackParams) -> ((f64, f64), (f64, f64)) {
        let mut t = self.clone();
        t.predict_to(at, p);
        ((t.x[0], Z95 * t.p[(0, 0)].sqrt()), (t.x[1], Z95 * t.p[(1, 1)].sqrt()))
    }

    /// Whether `later`, a track born after this one's last measurement, is consistent with
    /// being this object under a new id: it was born where this track expected the object at
    /// that instant, and its position and its bounded speed now both lie inside the 95 % gates
    /// of this track's prediction to its instant (three measurements at least, so that its
    /// speed comes from positions, not from a prior). The birth gate matters once the
    /// prediction is old: its gates grow until any car nearby fits them (campaign seed 3,
    /// index 6203: a car hidden while it braked to a stop in the zone was taken as
    /// explained by another car re-found 20 m behind it).
    pub fn explained_by(&self, later: &RoadTrack, p: &TrackParams) -> bool {
        if later.born <= self.measured || later.updates < 3 {
            return false;
        }
        let (x_at_birth, gate_at_birth) = self.predicted(later.born, p);
        if (later.born_x.0 - x_at_birth).abs() > gate_at_birth.hypot(later.born_x.1) {
            return false;
        }
        let Some((v, v_conf)) = later.speed().filter(|(_, c)| c.is_finite()) else { return false };
        let ((x_pred, x_gate), (v_pred, v_gate)) = self.predicted_state(later.measured, p);
        let dx = (later.x_m() - x_pred).abs();
        let dv = (v - v_pred).abs();
        dx <= x_gate.hypot(later.x_conf_m()) && dv <= v_gate.hypot(v_conf)
    }

    /// A position measured at the track's instant, with its 95 % half-width (an unbounded one
    /// carries no information and is skipped).
    pub fn update_position(&mut self, x_m: f64, x_conf_m: f64) {
        if x_conf_m.is_finite() {
            self.update(RowVector3::new(1.0, 0.0, 0.0), x_m, (x_conf_m / Z95).max(0.01));
            self.updates += 1;
        }
    }

    /// A stated speed with its 95 % half-width; only a bounded one is informative.
    pub fn update_speed(&mut self, v_mps: f64, v_conf_mps: f64) {
        if v_conf_mps.is_finite() {
            self.update(RowVector3::new(0.0, 1.0, 0.0), v_mps, (v_conf_mps / Z95).max(0.01) * std::f64::consts::SQRT_2);
            self.speed_bounded = true;
        }
    }

    fn update(&mut self, h: RowVector3<f64>, z: f64, sd: f64) {
        let mut s = (h * self.p * h.transpose())[(0, 0)] + sd * sd;
        // A manoeuvre the white-noise model did not expect (hard braking) shows as an
        // innovation far outside its predicted spread: widen the prediction by the excess
        // before the update, so that the track follows and its interval says how unsure it is
        // (adjustable process noise, Bar-Shalom et al. §11.2.2). 6.63 = χ²(1) at 99 %.
        let innovation = z - (h * self.x)[(0, 0)];
        let nis = innovation * innovation / s;
        if nis > NIS_99 {
            self.p *= nis / NIS_99;
            s = (h * self.p * h.transpose())[(0, 0)] + sd * sd;
        }
        let k = self.p * h.transpose() / s;
        self.x += k * innovation;
        // Joseph form: stays symmetric and positive under rounding.
        let i_kh = Matrix3::identity() - k * h;
        self.p = i_kh * self.p * i_kh.transpose() + k * k.transpose() * (sd * sd);
    }

    pub fn x_m(&self) -> f64 {
        self.x[0]
    }

    pub fn x_conf_m(&self) -> f64 {
        Z95 * self.p[(0, 0)].sqrt()
    }

    /// The acceleration and its 95 % half-width once three positions have been fused (two
    /// give a speed, the third its change), or `None` before.
    pub fn accel(&self) -> Option<(f64, f64)> {
        (self.updates > 2).then(|| (self.x[2], Z95 * self.p[(2, 2)].sqrt()))
    }

    /// The speed and its 95 % half-width, or `None` while nothing bounds it: one report
    /// without a bounded speed (the prior is no measurement).
    pub fn speed(&self) -> Option<(f64, f64)> {
        let (v, conf) = (self.x[1], Z95 * self.p[(1, 1)].sqrt());
        (self.updates > 1 || self.speed_bounded).then_some((v, conf))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    const P: TrackParams = TrackParams { jerk_sd_mps3: 1.0, initial_accel_sd_mps2: 1.5, initial_speed_sd_mps: 20.0 };

    #[test]
    fn speed_and_its_bound_come_from_positions_alone() {
        // A car at 14 m/s measured every 200 ms with a 4 m (95 %) position confidence and no
        // speed: after 3 s the speed is known to within about 2 m/s, and the truth is inside.
        let t0 = Instant::now();
        let mut t = RoadTrack::new(-120.0, 4.0, None, t0, &P);
        assert_eq!(t.speed(), None, "one position says nothing about speed");
        let mut noise = 0.7_f64;
        for k in 1..=15 {
            let at = t0 + Duration::from_millis(200 * k);
            t.predict_to(at, &P);
            noise = -noise * 0.9; // deterministic ±, inside the stated interval
            t.update_position(-120.0 + 14.0 * 0.2 * k as f64 + noise, 4.0);
        }
        let (v, conf) = t.speed().expect("known after 3 s");
        assert!((v - 14.0).abs() < conf && conf < 4.0, "{v} ± {conf}");
        // A stated, bounded speed tightens it further; an unbounded one changes nothing.
        let before = t.clone();
        t.update_speed(30.0, f64::INFINITY);
        assert_eq!(t, before);
        t.update_speed(14.0, 0.5);
        assert!(t.speed().unwrap().1 < conf);
    }

    #[test]
    fn an_accelerating_car_stays_inside_its_interval() {
        // 8 m/s, then 2.8 m/s² from 1 s on, measured every 200 ms (4 m, 95 %): the speed's
        // interval holds the truth throughout (the case a constant-velocity model lost).
        let t0 = Instant::now();
        let mut t = RoadTrack::new(-150.0, 4.0, None, t0, &P);
        let (mut x, mut v) = (-150.0, 8.0);
        let mut noise = 0.9_f64;
        for k in 1..=25 {
            let at = t0 + Duration::from_millis(200 * k);
            let a = if k > 5 { 2.8 } else { 0.0 };
            x += v * 0.2 + 0.5 * a * 0.04;
            v += a * 0.2;
            t.predict_to(at, &P);
            noise = -noise * 0.95;
            t.update_position(x + noise, 4.0);
            if k >= 10 {
                let (est, conf) = t.speed().unwrap();
                assert!((est - v).abs() <= conf, "step {k}: {est} ± {conf} vs {v}");
            }
        }
    }

    #[test]
    fn a_new_id_explains_a_vanished_one_only_if_born_where_it_was_expected() {
        // A car at −20 m/s, seen for 2 s with a 6 m position confidence (far from the pole),
        // vanishes; 2.5 s later a new id appears where it was headed (the switch), or 25 m
        // behind that (another car, re-found). Four reports later the other car also sits
        // inside the old track's gates, grown over 3.3 s of prediction; only the first was
        // born where the old one was expected.
        let t0 = Instant::now();
        let mut old = RoadTrack::new(100.0, 6.0, None, t0, &P);
        for k in 1..=10 {
            let at = t0 + Duration::from_millis(200 * k);
            old.predict_to(at, &P);
            old.update_position(100.0 - 20.0 * 0.2 * k as f64, 6.0);
        }
        let (vanished, x_vanished) = (old.measured, old.x_m());
        let born = vanished + Duration::from_millis(2500);
        let new_at = |offset: f64| {
            let x0 = x_vanished - 20.0 * 2.5 + offset;
            let mut t = RoadTrack::new(x0, 2.0, None, born, &P);
            for k in 1..=4 {
                let at = born + Duration::from_millis(200 * k);
                t.predict_to(at, &P);
                t.update_position(x0 - 20.0 * 0.2 * k as f64, 2.0);
            }
            t
        };
        assert!(old.explained_by(&new_at(0.0), &P), "the switched id");
        let other = new_at(25.0);
        let ((x, x_gate), (v, v_gate)) = old.predicted_state(other.measured, &P);
        let (ov, ov_conf) = other.speed().unwrap();
        assert!(
            (other.x_m() - x).abs() <= x_gate.hypot(other.x_conf_m()) && (ov - v).abs() <= v_gate.hypot(ov_conf),
            "the other car is inside the grown gates now"
        );
        assert!(!old.explained_by(&other, &P), "but it was born 25 m from where the old one was headed");
    }
}
