//! The Zone of Danger and when a road user can reach it: the zone along the road line, the
//! physical worst case inside a sender's confidence (the class's acceleration, the site's speed
//! cap), and the entry and exit times it gives. World-independent: `world` fuses the objects,
//! this module times each one against the zone.

use serde::{Deserialize, Deserializer, Serialize};

/// How hard a road user can speed up: four-wheeled vehicles (cars, vans, buses, trucks),
/// powered two-wheelers and objects of unknown class, or pedestrians and cyclists
/// (vulnerable road users on their own power).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Mobility {
    /// A four-wheeled vehicle: its acceleration is bounded by its class's largest and, at
    /// speed, by its power ([`ThreatModel::max_specific_power_w_per_kg`]).
    Vehicle,
    /// A motorcycle or moped, or a vehicle of unknown class: the class's acceleration at
    /// every speed (a motorcycle's power-to-weight is several times a car's, so no power
    /// bound is assumed).
    #[default]
    PoweredTwoWheeler,
    Vru,
}

impl Mobility {
    /// From a CPM object class (a motorcyclist is a VRU in the CDD but accelerates like a
    /// vehicle; an unknown class may be the fastest).
    pub fn of_cpm_class(c: &v2x::cpm::ObjectClassKind) -> Self {
        match c {
            v2x::cpm::ObjectClassKind::Pedestrian(_) | v2x::cpm::ObjectClassKind::Bicyclist(_) => Mobility::Vru,
            v2x::cpm::ObjectClassKind::Vehicle(_) => Mobility::Vehicle,
            _ => Mobility::PoweredTwoWheeler,
        }
    }

    /// From a CAM's StationType (CDD: 0 unknown, 1 pedestrian, 2 cyclist, 3 moped, 4 motorcycle,
    /// 5 passenger car, 6 bus, 7 light truck, 8 heavy truck, 9 trailer, 10 special vehicle, 11
    /// tram, 15 road-side unit).
    pub fn of_station_type(t: u8) -> Self {
        match t {
            1 | 2 => Mobility::Vru,
            5..=11 => Mobility::Vehicle,
            _ => Mobility::PoweredTwoWheeler,
        }
    }
}

/// What the worst case inside a sender's confidence may do (ZoD timing), kept physical: a
/// road user speeds up at most at its class's acceleration — for a four-wheeled vehicle no
/// more than its power allows at the speed it has reached, a = P/(m v) (the power-limited
/// regime of longitudinal vehicle dynamics; Gillespie, *Fundamentals of Vehicle Dynamics*,
/// ch. 2) — and only until the fastest speed the site allows it (the speed limit × a margin
/// for speeders, or the class's own maximum); one already measured faster keeps its measured
/// speed (it is evidence, the cap is not).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThreatModel {
    /// The speed assumed towards the zone for an object whose speed is unknown (m/s); the
    /// vehicle cap in a configured robot.
    pub unknown_speed_mps: f64,
    /// The fastest a vehicle may go, and a pedestrian or cyclist (m/s).
    pub max_speed_mps: f64,
    pub max_speed_vru_mps: f64,
    /// The largest acceleration a vehicle moving towards the zone may add (m/s²).
    pub max_accel_mps2: f64,
    /// The same for pedestrians and cyclists.
    pub max_accel_vru_mps2: f64,
    /// The largest power per mass a four-wheeled vehicle puts on the road (W/kg = m²/s³): above
    /// P/a its acceleration is at most P/v. Infinite = no power bound.
    pub max_specific_power_w_per_kg: f64,
    /// The hardest any road user can brake (m/s²): how slowly one leaving the zone may leave.
    pub max_decel_mps2: f64,
}

impl ThreatModel {
    /// Exactly the seed paper's constant velocity: no unknown speeds assumed, no acceleration.
    pub const CONSTANT_VELOCITY: ThreatModel = ThreatModel {
        unknown_speed_mps: 0.0,
        max_speed_mps: f64::INFINITY,
        max_speed_vru_mps: f64::INFINITY,
        max_accel_mps2: 0.0,
        max_accel_vru_mps2: 0.0,
        max_specific_power_w_per_kg: f64::INFINITY,
        max_decel_mps2: f64::INFINITY,
    };

    fn max_accel(&self, m: Mobility) -> f64 {
        match m {
            Mobility::Vehicle | Mobility::PoweredTwoWheeler => self.max_accel_mps2,
            Mobility::Vru => self.max_accel_vru_mps2,
        }
    }

    fn max_speed(&self, m: Mobility) -> f64 {
        match m {
            Mobility::Vehicle | Mobility::PoweredTwoWheeler => self.max_speed_mps,
            Mobility::Vru => self.max_speed_vru_mps.min(self.max_speed_mps),
        }
    }

    fn max_power(&self, m: Mobility) -> f64 {
        match m {
            Mobility::Vehicle => self.max_specific_power_w_per_kg,
            Mobility::PoweredTwoWheeler | Mobility::Vru => f64::INFINITY,
        }
    }

    /// The earliest time to cover `gap_m` starting at `u_mps` towards the zone: full
    /// acceleration a₀ up to v₁ = P/a₀, then the power limit (a = P/v) up to the cap, then the
    /// cap (a road user already above it keeps its speed).
    pub fn earliest_time_s(&self, gap_m: f64, u_mps: f64, m: Mobility) -> f64 {
        let (a, cap, power) = (self.max_accel(m).max(0.0), self.max_speed(m), self.max_power(m).max(0.0));
        if gap_m <= 0.0 {
            return 0.0;
        }
        if a <= 0.0 || power <= 0.0 || u_mps >= cap {
            return gap_m / u_mps;
        }
        let mut t = 0.0;
        let (mut v, mut gap) = (u_mps.max(0.0), gap_m);
        // Phase 1: constant a₀ up to v₁ = min(P/a₀, cap).
        let v1 = (power / a).min(cap);
        if v < v1 {
            let t1 = (v1 - v) / a;
            let d1 = v * t1 + 0.5 * a * t1 * t1;
            if gap <= d1 {
                // gap = v t + ½ a t²
                return (-v + (v * v + 2.0 * a * gap).sqrt()) / a;
            }
            (t, v, gap) = (t1, v1, gap - d1);
        }
        // Phase 2: constant power, dv/dt = P/v, so v² grows by 2P per second and the distance
        // from v to w is (w³ − v³)/(3P).
        if v < cap && power.is_finite() {
            let d2 = (cap.powi(3) - v.powi(3)) / (3.0 * power);
            if gap <= d2 {
                let w = (v.powi(3) + 3.0 * power * gap).cbrt();
                return t + (w * w - v * v) / (2.0 * power);
            }
            (t, v, gap) = (t + (cap * cap - v * v) / (2.0 * power), cap, gap - d2);
        }
        // Phase 3: the cap.
        t + gap / v
    }
}

/// The zone around the robot, as an interval of the road line.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ZoneOfDanger {
    pub start_m: f64,
    pub end_m: f64,
    /// Across the road: objects whose lateral offset lies outside are on another road. An
    /// unlimited side is ±∞, which JSON writes as null.
    #[serde(deserialize_with = "null_is_minus_infinity")]
    pub lateral_min_m: f64,
    #[serde(deserialize_with = "null_is_plus_infinity")]
    pub lateral_max_m: f64,
}

fn null_is_minus_infinity<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NEG_INFINITY))
}

fn null_is_plus_infinity<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::INFINITY))
}

/// Entry and exit times of an object into the ZoD under constant velocity.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ZodTiming {
    /// Seconds until the object enters (0 when already inside); `None` = never.
    pub t_enter_s: Option<f64>,
    /// Seconds until it leaves; `None` = never (stopped inside, or never enters).
    pub t_exit_s: Option<f64>,
}

/// Below this a vehicle counts as stopped.
pub const STOPPED_MPS: f64 = 0.1;

/// A speed known to within this (95 % half-width, m/s) tells a stopped or receding road user
/// from one that may approach; a wider interval that reaches towards the zone is a threat at
/// its top.
pub const KNOWN_SPEED_CONF_MPS: f64 = 2.0;

/// The least distance a road user at `v_mps` covers in `dt_s` braking at `decel_mps2`:
/// v t − ½ b t², or its stopping distance v²/2b when it stops sooner (an infinite
/// deceleration: it may stop at once).
pub fn least_distance_m(v_mps: f64, dt_s: f64, decel_mps2: f64) -> f64 {
    let b = decel_mps2.max(1e-9);
    if v_mps > b * dt_s {
        v_mps * dt_s - 0.5 * b * dt_s * dt_s
    } else {
        v_mps * v_mps / (2.0 * b)
    }
}

impl ZoneOfDanger {
    /// A zone `length_m` long centred on the robot's projection `robot_x_m`.
    pub fn around(robot_x_m: f64, length_m: f64) -> Self {
        Self {
            start_m: robot_x_m - length_m / 2.0,
            end_m: robot_x_m + length_m / 2.0,
            lateral_min_m: f64::NEG_INFINITY,
            lateral_max_m: f64::INFINITY,
        }
    }

    /// Limits the zone across the road to `width_m` centred on the robot's lateral offset.
    pub fn with_width(mut self, robot_lateral_m: f64, width_m: f64) -> Self {
        self.lateral_min_m = robot_lateral_m - width_m / 2.0;
        self.lateral_max_m = robot_lateral_m + width_m / 2.0;
        self
    }

    /// Whether a lateral offset lies within the zone's width.
    pub fn covers_lateral(&self, lateral_m: f64) -> bool {
        (self.lateral_min_m..=self.lateral_max_m).contains(&lateral_m)
    }

    pub fn contains(&self, x: f64) -> bool {
        (self.start_m..=self.end_m).contains(&x)
    }

    /// Constant-velocity entry/exit: inside → t_enter 0; approaching → distance to the near
    /// edge over speed; receding or stopped outside → never.
    pub fn timing(&self, x: f64, v: f64) -> ZodTiming {
        let moving = v.abs() > STOPPED_MPS;
        if self.contains(x) {
            let t_exit = if !moving {
                None
            } else if v > 0.0 {
                Some((self.end_m - x) / v)
            } else {
                Some((x - self.start_m) / -v)
            };
            return ZodTiming { t_enter_s: Some(0.0), t_exit_s: t_exit };
        }
        if x < self.start_m && v > STOPPED_MPS {
            return ZodTiming { t_enter_s: Some((self.start_m - x) / v), t_exit_s: Some((self.end_m - x) / v) };
        }
        if x > self.end_m && v < -STOPPED_MPS {
            return ZodTiming { t_enter_s: Some((x - self.end_m) / -v), t_exit_s: Some((x - self.start_m) / -v) };
        }
        ZodTiming { t_enter_s: None, t_exit_s: None }
    }

    /// Whether a road user that overlapped the zone when it was measured has surely left it
    /// `dt_s` later: from the trailing end of its position interval, at the slowest speed
    /// inside its confidence, braking as hard as any road user can (`m.max_decel_mps2`), it
    /// has passed the far edge in its direction of travel. A speed that is unknown, unbounded
    /// or may be zero proves nothing (it may have stopped inside).
    pub fn surely_left(&self, x: f64, x_conf: f64, v: Option<f64>, v_conf: f64, dt_s: f64, m: &ThreatModel) -> bool {
        let Some(v) = v else { return false };
        let slowest = v.abs() - v_conf;
        // (NaN, from an unbounded confidence, fails the comparison too.)
        if slowest.is_nan() || slowest <= STOPPED_MPS || !x_conf.is_finite() || dt_s <= 0.0 {
            return false;
        }
        let d_min = least_distance_m(slowest, dt_s, m.max_decel_mps2);
        let dir = v.signum();
        let trailing = x - dir * x_conf + dir * d_min;
        if dir > 0.0 {
            trailing > self.end_m
        } else {
            trailing < self.start_m
        }
    }

    /// Entry and exit under the worst case inside the confidences: the nearest position of the
    /// 95 % interval, the fastest speed towards the zone, and `m.max_accel_mps2` on top while
    /// the object moves towards it. An object of unknown speed anywhere within reach may enter
    /// at `m.unknown_speed_mps` from either side; a stopped or receding one stays out (as in
    /// the constant-velocity rule). Exit times are the nominal constant-velocity ones.
    pub fn worst_case_timing(
        &self,
        x: f64,
        x_conf: f64,
        v: Option<f64>,
        v_conf: f64,
        mobility: Mobility,
        m: &ThreatModel,
    ) -> ZodTiming {
        let nominal = v.map_or(ZodTiming { t_enter_s: None, t_exit_s: None }, |v| self.timing(x, v));
        if x + x_conf >= self.start_m && x - x_conf <= self.end_m {
            return ZodTiming { t_enter_s: Some(0.0), t_exit_s: nominal.t_exit_s.filter(|_| self.contains(x)) };
        }
        let below = x < self.start_m;
        let gap = if below { self.start_m - (x + x_conf) } else { (x - x_conf) - self.end_m };
        let Some(v) = v else {
            let unknown = m.unknown_speed_mps.min(m.max_speed(mobility));
            let t = (unknown > 0.0).then(|| gap / unknown);
            return ZodTiming { t_enter_s: t, t_exit_s: None };
        };
        let towards = if below { v } else { -v };
        let v_conf = v_conf.max(0.0);
        // Stopped or receding stays out (the seed paper's rule) when the confidence says so:
        // the whole interval is, or the speed is known to within KNOWN_SPEED_CONF_MPS (a
        // parked car does not count as leaving its place at the top of its interval).
        if towards + v_conf <= STOPPED_MPS || (towards <= STOPPED_MPS && v_conf <= KNOWN_SPEED_CONF_MPS) {
            return nominal;
        }
        // The fastest speed inside the confidence, but no faster than the cap allows — unless
        // the measured speed itself is faster (an unbounded confidence is the cap).
        let u = (towards + v_conf).min(m.max_speed(mobility)).max(towards);
        ZodTiming { t_enter_s: Some(m.earliest_time_s(gap, u, mobility)), t_exit_s: nominal.t_exit_s }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const M: ThreatModel = ThreatModel { max_decel_mps2: 10.0, ..ThreatModel::CONSTANT_VELOCITY };

    #[test]
    fn a_road_user_has_left_only_if_it_would_have_even_braking_at_the_hardest() {
        let z = ZoneOfDanger::around(0.0, 50.0);
        // Measured 1 m short of the far edge (±1 m) at 16 ± 1 m/s, 0.9 s ago: even braking at
        // 10 m/s² it covers 15 × 0.9 − ½ 10 0.81 = 9.45 m > the 2 m to leave.
        assert!(z.surely_left(24.0, 1.0, Some(16.0), 1.0, 0.9, &M));
        // The same 0.1 s after the measurement: 1.45 m covered, not yet out.
        assert!(!z.surely_left(24.0, 1.0, Some(16.0), 1.0, 0.1, &M));
        // Deep inside, slow: it may have stopped inside (2²/20 = 0.2 m of braking distance).
        assert!(!z.surely_left(0.0, 1.0, Some(3.0), 1.0, 5.0, &M));
        // Unknown, unbounded or possibly zero speed proves nothing.
        assert!(!z.surely_left(24.0, 1.0, None, 0.0, 5.0, &M));
        assert!(!z.surely_left(24.0, 1.0, Some(16.0), f64::INFINITY, 5.0, &M));
        assert!(!z.surely_left(24.0, 1.0, Some(1.0), 1.0, 5.0, &M));
        // Westbound, leaving over the near edge.
        assert!(z.surely_left(-24.0, 1.0, Some(-16.0), 1.0, 0.9, &M));
    }

    #[test]
    fn the_power_bound_slows_only_fast_vehicles() {
        let m = ThreatModel { max_accel_mps2: 3.0, max_specific_power_w_per_kg: 40.0, max_speed_mps: 33.0, ..M };
        let free = ThreatModel { max_specific_power_w_per_kg: f64::INFINITY, ..m };
        // Below P/a = 13.3 m/s for the whole gap: the same as constant 3 m/s².
        let t = m.earliest_time_s(20.0, 5.0, Mobility::Vehicle);
        assert!((t - free.earliest_time_s(20.0, 5.0, Mobility::Vehicle)).abs() < 1e-12);
        // From 20 m/s over 100 m: at most 2 m/s² and falling, so later than at 3 m/s² and
        // earlier than at constant speed.
        let (p, f) =
            (m.earliest_time_s(100.0, 20.0, Mobility::Vehicle), free.earliest_time_s(100.0, 20.0, Mobility::Vehicle));
        assert!(f < p && p < 5.0, "{f} {p}");
        // A motorcycle keeps the full acceleration.
        assert_eq!(m.earliest_time_s(100.0, 20.0, Mobility::PoweredTwoWheeler), f);
    }
}
