//! The Zone of Danger and when a road user can reach it: the zone along the road line, the
//! physical worst case inside a sender's confidence (the class's acceleration, the site's speed
//! cap), and the entry and exit times it gives. World-independent: `world` fuses the objects,
//! this module times each one against the zone.

use serde::{Deserialize, Deserializer, Serialize};

/// How hard a road user can speed up: vehicles (cars, trucks, motorcycles, unknown) or
/// pedestrians and cyclists (vulnerable road users on their own power).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Mobility {
    #[default]
    Vehicle,
    Vru,
}

impl Mobility {
    /// From a CPM object class (a motorcyclist is a VRU in the CDD but accelerates like a vehicle).
    pub fn of_cpm_class(c: &v2x::cpm::ObjectClassKind) -> Self {
        match c {
            v2x::cpm::ObjectClassKind::Pedestrian(_) | v2x::cpm::ObjectClassKind::Bicyclist(_) => Mobility::Vru,
            _ => Mobility::Vehicle,
        }
    }

    /// From a CAM's StationType (CDD: 1 pedestrian, 2 cyclist, 3 moped, 4 motorcycle, 5.. vehicles).
    pub fn of_station_type(t: u8) -> Self {
        if matches!(t, 1 | 2) {
            Mobility::Vru
        } else {
            Mobility::Vehicle
        }
    }
}

/// What the worst case inside a sender's confidence may do (ZoD timing), kept physical: a
/// road user speeds up at most at its class's acceleration, and only until the fastest speed
/// the site allows it (the speed limit × a margin for speeders, or the class's own maximum);
/// one already measured faster keeps its measured speed (it is evidence, the cap is not).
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
}

impl ThreatModel {
    /// Exactly the seed paper's constant velocity: no unknown speeds assumed, no acceleration.
    pub const CONSTANT_VELOCITY: ThreatModel =
        ThreatModel { unknown_speed_mps: 0.0, max_speed_mps: f64::INFINITY, max_speed_vru_mps: f64::INFINITY, max_accel_mps2: 0.0, max_accel_vru_mps2: 0.0 };

    fn max_accel(&self, m: Mobility) -> f64 {
        match m {
            Mobility::Vehicle => self.max_accel_mps2,
            Mobility::Vru => self.max_accel_vru_mps2,
        }
    }

    fn max_speed(&self, m: Mobility) -> f64 {
        match m {
            Mobility::Vehicle => self.max_speed_mps,
            Mobility::Vru => self.max_speed_vru_mps.min(self.max_speed_mps),
        }
    }

    /// The earliest time to cover `gap_m` starting at `u_mps` towards the zone: full
    /// acceleration up to the cap, then the cap (a road user already above it keeps its speed).
    pub fn earliest_time_s(&self, gap_m: f64, u_mps: f64, m: Mobility) -> f64 {
        let (a, cap) = (self.max_accel(m).max(0.0), self.max_speed(m));
        if gap_m <= 0.0 {
            return 0.0;
        }
        if a <= 0.0 || u_mps >= cap {
            return gap_m / u_mps;
        }
        let t_cap = (cap - u_mps) / a;
        let d_cap = u_mps * t_cap + 0.5 * a * t_cap * t_cap;
        if gap_m <= d_cap {
            // gap = u t + ½ a t²
            (-u_mps + (u_mps * u_mps + 2.0 * a * gap_m).sqrt()) / a
        } else {
            t_cap + (gap_m - d_cap) / cap
        }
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

impl ZoneOfDanger {
    /// A zone `length_m` long centred on the robot's projection `robot_x_m`.
    pub fn around(robot_x_m: f64, length_m: f64) -> Self {
        Self { start_m: robot_x_m - length_m / 2.0, end_m: robot_x_m + length_m / 2.0, lateral_min_m: f64::NEG_INFINITY, lateral_max_m: f64::INFINITY }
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
            let t_exit = if !moving { None } else if v > 0.0 { Some((self.end_m - x) / v) } else { Some((x - self.start_m) / -v) };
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

    /// Entry and exit under the worst case inside the confidences: the nearest position of the
    /// 95 % interval, the fastest speed towards the zone, and `m.max_accel_mps2` on top while
    /// the object moves towards it. An object of unknown speed anywhere within reach may enter
    /// at `m.unknown_speed_mps` from either side; a stopped or receding one stays out (as in
    /// the constant-velocity rule). Exit times are the nominal constant-velocity ones.
    pub fn worst_case_timing(&self, x: f64, x_conf: f64, v: Option<f64>, v_conf: f64, mobility: Mobility, m: &ThreatModel) -> ZodTiming {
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
