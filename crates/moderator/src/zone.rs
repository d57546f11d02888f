//! The Zone of Danger and when a road user can reach it: the zone along the road line, the
//! physical worst case inside a sender's confidence (the class's acceleration, the site's speed
//! cap), and the entry and exit times it gives. World-independent: `world` fuses the objects,
//! this module times each one against the zone.

use serde::{Deserialize, Deserializer, Serialize};
use v2x::road_class::RoadClass;

/// What a road user is, as far as how fast it can reach the zone goes: the road classes of
/// [`v2x::road_class::RoadClass`] the threat model tells apart, and `Unknown` (the fastest of
/// them at every point: a sender that did not say may have sent anything).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ThreatClass {
    Pedestrian,
    Bicycle,
    Motorcycle,
    Car,
    Van,
    /// Buses and trucks.
    HeavyVehicle,
    #[default]
    Unknown,
}

impl ThreatClass {
    pub const ALL: [ThreatClass; 7] = [
        ThreatClass::Pedestrian,
        ThreatClass::Bicycle,
        ThreatClass::Motorcycle,
        ThreatClass::Car,
        ThreatClass::Van,
        ThreatClass::HeavyVehicle,
        ThreatClass::Unknown,
    ];

    pub fn name(self) -> &'static str {
        match self {
            ThreatClass::Pedestrian => "pedestrian",
            ThreatClass::Bicycle => "bicycle",
            ThreatClass::Motorcycle => "motorcycle",
            ThreatClass::Car => "car",
            ThreatClass::Van => "van",
            ThreatClass::HeavyVehicle => "heavy_vehicle",
            ThreatClass::Unknown => "unknown",
        }
    }

    pub fn of_road_class(c: Option<RoadClass>) -> Self {
        match c {
            Some(RoadClass::Pedestrian) => ThreatClass::Pedestrian,
            Some(RoadClass::Bicycle) => ThreatClass::Bicycle,
            Some(RoadClass::Motorcycle) => ThreatClass::Motorcycle,
            Some(RoadClass::Car) => ThreatClass::Car,
            Some(RoadClass::Van) => ThreatClass::Van,
            Some(RoadClass::Bus | RoadClass::Truck) => ThreatClass::HeavyVehicle,
            None => ThreatClass::Unknown,
        }
    }

    /// From a CPM object class (a class the CDD cannot map to a road class is unknown).
    pub fn of_cpm_class(c: &v2x::cpm::ObjectClassKind) -> Self {
        Self::of_road_class(c.road_class())
    }

    /// From a CAM's StationType (CDD: 0 unknown, 1 pedestrian, 2 cyclist, 3 moped, 4 motorcycle,
    /// 5 passenger car, 6 bus, 7 light truck, 8 heavy truck, 9 trailer, 10 special vehicle, 11
    /// tram, 15 road-side unit).
    pub fn of_station_type(t: u8) -> Self {
        match t {
            1 => ThreatClass::Pedestrian,
            2 => ThreatClass::Bicycle,
            3 | 4 => ThreatClass::Motorcycle,
            5 | 10 => ThreatClass::Car,
            7 => ThreatClass::Van,
            6 | 8 | 9 | 11 => ThreatClass::HeavyVehicle,
            _ => ThreatClass::Unknown,
        }
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// One class's physical envelope towards the zone.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassBounds {
    /// The largest acceleration it adds (m/s²).
    pub max_accel_mps2: f64,
    /// The largest power per mass it puts on the road (W/kg = m²/s³): above P/a its
    /// acceleration is at most P/v. Infinite = no power bound.
    pub max_specific_power_w_per_kg: f64,
    /// How fast its acceleration can rise (m/s³): from its current acceleration it reaches
    /// the bound no sooner than this allows. Infinite = at once.
    pub max_jerk_mps3: f64,
    /// Its own top speed (m/s), below the site's cap where the class cannot reach it
    /// (infinite = the cap).
    pub max_speed_mps: f64,
}

impl ClassBounds {
    /// Constant acceleration `a` up to the cap: no power or jerk bound.
    pub const fn accel(a: f64) -> ClassBounds {
        ClassBounds { max_accel_mps2: a, ..ClassBounds::STILL }
    }

    pub const STILL: ClassBounds = ClassBounds {
        max_accel_mps2: 0.0,
        max_specific_power_w_per_kg: f64::INFINITY,
        max_jerk_mps3: f64::INFINITY,
        max_speed_mps: f64::INFINITY,
    };

    /// The envelope that holds every one of `all`: the largest acceleration, power, jerk and
    /// speed of any (what an object of unknown class is granted).
    pub fn widest(all: &[ClassBounds]) -> ClassBounds {
        all.iter().fold(
            ClassBounds {
                max_accel_mps2: 0.0,
                max_specific_power_w_per_kg: 0.0,
                max_jerk_mps3: 0.0,
                max_speed_mps: 0.0,
            },
            |w, b| ClassBounds {
                max_accel_mps2: w.max_accel_mps2.max(b.max_accel_mps2),
                max_specific_power_w_per_kg: w.max_specific_power_w_per_kg.max(b.max_specific_power_w_per_kg),
                max_jerk_mps3: w.max_jerk_mps3.max(b.max_jerk_mps3),
                max_speed_mps: w.max_speed_mps.max(b.max_speed_mps),
            },
        )
    }
}

/// What the worst case inside a sender's confidence may do (ZoD timing), kept physical and
/// class by class: a road user speeds up at most at its class's acceleration — no more than
/// its power allows at the speed it has reached, a = P/(m v) (the power-limited regime of
/// longitudinal vehicle dynamics; Gillespie, *Fundamentals of Vehicle Dynamics*, ch. 2) — its
/// acceleration rises from what it is now no faster than the class's jerk, and it goes only
/// up to the fastest speed the site allows (the cap) or its class's own top; one already
/// measured faster keeps its measured speed (it is evidence, the cap is not).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThreatModel {
    /// The speed assumed towards the zone for an object whose speed is unknown (m/s); the
    /// vehicle cap in a configured robot.
    pub unknown_speed_mps: f64,
    /// The site's speed cap (m/s): the fastest anything goes unless measured faster.
    pub max_speed_mps: f64,
    /// Per [`ThreatClass`], in its order (`Unknown` last).
    pub classes: [ClassBounds; 7],
    /// The cap per lane, learned from the site's measured speeds ([`crate::speed_cap`]; index
    /// 0: traffic along the road line, 1: against it), replacing `max_speed_mps` and
    /// `unknown_speed_mps` for a road user approaching in that direction. None = not learned.
    pub lane_cap_mps: Option<[f64; 2]>,
    /// The hardest any road user can brake (m/s²): how slowly one leaving the zone may leave.
    pub max_decel_mps2: f64,
}

impl ThreatModel {
    /// Exactly the seed paper's constant velocity: no unknown speeds assumed, no acceleration.
    pub const CONSTANT_VELOCITY: ThreatModel = ThreatModel {
        unknown_speed_mps: 0.0,
        max_speed_mps: f64::INFINITY,
        classes: [ClassBounds::STILL; 7],
        lane_cap_mps: None,
        max_decel_mps2: f64::INFINITY,
    };

    /// The model for a road user approaching in `direction` (+1 along the road line): the
    /// lane's learned cap, where there is one.
    pub fn for_direction(&self, direction: f64) -> ThreatModel {
        match self.lane_cap_mps {
            Some(c) => {
                let cap = c[usize::from(direction < 0.0)];
                ThreatModel { max_speed_mps: cap, unknown_speed_mps: cap, ..*self }
            }
            None => *self,
        }
    }

    /// This model with class `c`'s bounds replaced.
    pub fn with(mut self, c: ThreatClass, b: ClassBounds) -> Self {
        self.classes[c.index()] = b;
        self
    }

    pub fn bounds(&self, c: ThreatClass) -> &ClassBounds {
        &self.classes[c.index()]
    }

    fn max_speed(&self, c: ThreatClass) -> f64 {
        self.bounds(c).max_speed_mps.min(self.max_speed_mps)
    }

    /// The envelope's acceleration bound at speed `v` for class bounds `b`.
    fn accel_limit(b: &ClassBounds, v: f64) -> f64 {
        let a = b.max_accel_mps2.max(0.0);
        let p = b.max_specific_power_w_per_kg.max(0.0);
        if p.is_finite() && v > 0.0 {
            a.min(p / v)
        } else {
            a
        }
    }

    /// The earliest time to cover `gap_m` starting at `u_mps` towards the zone, with the
    /// acceleration at full bound from now on (nothing known of the current one).
    pub fn earliest_time_s(&self, gap_m: f64, u_mps: f64, c: ThreatClass) -> f64 {
        self.earliest_time_from_s(gap_m, u_mps, None, c)
    }

    /// The earliest time to cover `gap_m` starting at `u_mps` towards the zone: if `accel_hi`
    /// (the top of the 95 % interval of its current acceleration towards the zone) is known,
    /// its acceleration rises from there at the class's jerk until it meets the bound; then
    /// full acceleration a₀ up to v₁ = P/a₀, the power limit (a = P/v) up to the cap, the
    /// cap (a road user already above it keeps its speed). An acceleration measured above the
    /// class's bound is evidence: it stands in for the bound.
    pub fn earliest_time_from_s(&self, gap_m: f64, u_mps: f64, accel_hi: Option<f64>, c: ThreatClass) -> f64 {
        let mut b = *self.bounds(c);
        let cap = self.max_speed(c);
        if gap_m <= 0.0 {
            return 0.0;
        }
        let (mut t, mut v, mut gap) = (0.0, u_mps.max(0.0), gap_m);
        if let Some(a_hi) = accel_hi.filter(|a| a.is_finite()) {
            b.max_accel_mps2 = b.max_accel_mps2.max(a_hi);
            let j = b.max_jerk_mps3;
            let mut a = a_hi.min(Self::accel_limit(&b, v));
            // The jerk phase, stepped: the acceleration rises at j until it meets the
            // envelope (at most (a₀ − a)/j, a second or so). Within a step the jerk is
            // constant, x(s) = v s + a s²/2 + j s³/6, solved by bisection where it covers the
            // gap; a road user braking to a stop stands (it does not reverse) and may start
            // again from zero acceleration.
            const DT: f64 = 0.02;
            let mut steps = 0;
            while j.is_finite() && a < Self::accel_limit(&b, v) - 1e-9 && v < cap && steps < 5000 {
                steps += 1;
                let mut dt = DT.min((Self::accel_limit(&b, v) - a) / j).max(1e-4);
                let speed = |s: f64| v + a * s + 0.5 * j * s * s;
                let dist = |s: f64| v * s + 0.5 * a * s * s + j * s * s * s / 6.0;
                let stops = a < 0.0 && speed(dt.min(-a / j)) < 0.0;
                if stops {
                    // The first root of the speed.
                    let (mut lo, mut hi) = (0.0, dt.min(-a / j));
                    for _ in 0..40 {
                        let mid = 0.5 * (lo + hi);
                        if speed(mid) > 0.0 {
                            lo = mid
                        } else {
                            hi = mid
                        }
                    }
                    dt = hi;
                }
                let d = dist(dt).max(0.0);
                if d >= gap {
                    let (mut lo, mut hi) = (0.0, dt);
                    for _ in 0..40 {
                        let mid = 0.5 * (lo + hi);
                        if dist(mid) >= gap {
                            hi = mid
                        } else {
                            lo = mid
                        }
                    }
                    return t + hi;
                }
                let v_next = if stops { 0.0 } else { speed(dt) };
                if v_next >= cap {
                    // At the cap inside the step: the rest at the cap (from the step's start,
                    // an earlier arrival than the truth: on the safe side).
                    return t + gap / cap;
                }
                (t, v, gap, a) = (t + dt, v_next, gap - d, if stops { 0.0 } else { a + j * dt });
            }
        }
        t + self.envelope_time_s(gap, v, &b, cap)
    }

    /// From speed `v`, covering `gap` with the acceleration at the envelope's bound.
    fn envelope_time_s(&self, gap_m: f64, u_mps: f64, b: &ClassBounds, cap: f64) -> f64 {
        let (a, power) = (b.max_accel_mps2.max(0.0), b.max_specific_power_w_per_kg.max(0.0));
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
    /// 95 % interval, the fastest speed towards the zone, and the class's envelope on top while
    /// the object moves towards it — from the top of its current acceleration's interval when
    /// `accel` (along the road, with its 95 % half-width) is known, at the class's jerk. An object of unknown speed anywhere within reach may enter
    /// at `m.unknown_speed_mps` from either side; a stopped or receding one stays out (as in
    /// the constant-velocity rule). Exit times are the nominal constant-velocity ones.
    #[allow(clippy::too_many_arguments)] // one road user's measured state, each value with its bound
    pub fn worst_case_timing(
        &self,
        x: f64,
        x_conf: f64,
        v: Option<f64>,
        v_conf: f64,
        accel: Option<(f64, f64)>,
        class: ThreatClass,
        m: &ThreatModel,
    ) -> ZodTiming {
        let nominal = v.map_or(ZodTiming { t_enter_s: None, t_exit_s: None }, |v| self.timing(x, v));
        if x + x_conf >= self.start_m && x - x_conf <= self.end_m {
            return ZodTiming { t_enter_s: Some(0.0), t_exit_s: nominal.t_exit_s.filter(|_| self.contains(x)) };
        }
        let below = x < self.start_m;
        let lane = m.for_direction(if below { 1.0 } else { -1.0 });
        let m = &lane;
        let gap = if below { self.start_m - (x + x_conf) } else { (x - x_conf) - self.end_m };
        let Some(v) = v else {
            let unknown = m.unknown_speed_mps.min(m.max_speed(class));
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
        let u = (towards + v_conf).min(m.max_speed(class)).max(towards);
        let accel_hi = accel.filter(|(_, c)| c.is_finite()).map(|(a, c)| if below { a } else { -a } + c.max(0.0));
        ZodTiming { t_enter_s: Some(m.earliest_time_from_s(gap, u, accel_hi, class)), t_exit_s: nominal.t_exit_s }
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
        let car = ClassBounds {
            max_accel_mps2: 3.0,
            max_specific_power_w_per_kg: 40.0,
            max_jerk_mps3: f64::INFINITY,
            max_speed_mps: f64::INFINITY,
        };
        let moto = ClassBounds { max_specific_power_w_per_kg: f64::INFINITY, ..car };
        let mut m = ThreatModel { max_speed_mps: 33.0, ..M };
        m.classes[ThreatClass::Car.index()] = car;
        m.classes[ThreatClass::Motorcycle.index()] = moto;
        let mut free = m;
        free.classes[ThreatClass::Car.index()] = moto;
        // Below P/a = 13.3 m/s for the whole gap: the same as constant 3 m/s².
        let t = m.earliest_time_s(20.0, 5.0, ThreatClass::Car);
        assert!((t - free.earliest_time_s(20.0, 5.0, ThreatClass::Car)).abs() < 1e-12);
        // From 20 m/s over 100 m: at most 2 m/s² and falling, so later than at 3 m/s² and
        // earlier than at constant speed.
        let (p, f) =
            (m.earliest_time_s(100.0, 20.0, ThreatClass::Car), free.earliest_time_s(100.0, 20.0, ThreatClass::Car));
        assert!(f < p && p < 5.0, "{f} {p}");
        // A motorcycle keeps the full acceleration.
        assert_eq!(m.earliest_time_s(100.0, 20.0, ThreatClass::Motorcycle), f);
    }

    /// The envelope integrated by brute force (1 µs... 0.1 ms steps), independently of the
    /// phases `earliest_time_from_s` solves: a(t) = min(a(0) + j t, a₀, P/v), v ≤ cap, a road
    /// user that brakes to a stop stands and starts again from zero acceleration.
    fn integrate(gap: f64, u: f64, a_start: f64, b: &ClassBounds, cap: f64) -> f64 {
        let (mut t, mut x, mut v, mut a) = (0.0, 0.0, u, a_start);
        let dt = 1e-4;
        while x < gap {
            let lim = b.max_accel_mps2.min(b.max_specific_power_w_per_kg / v.max(1e-9));
            a = (a + b.max_jerk_mps3 * dt).min(lim);
            let v_next = (v + a * dt).clamp(0.0, cap);
            if v_next == 0.0 {
                a = a.max(0.0);
            }
            x += 0.5 * (v + v_next) * dt;
            (v, t) = (v_next, t + dt);
        }
        t
    }

    #[test]
    fn a_car_on_the_jerk_limited_envelope_arrives_when_earliest_time_says() {
        let car = ClassBounds {
            max_accel_mps2: 3.0,
            max_specific_power_w_per_kg: 40.0,
            max_jerk_mps3: 10.0,
            max_speed_mps: f64::INFINITY,
        };
        let mut m = ThreatModel { max_speed_mps: 25.0, ..M };
        m.classes[ThreatClass::Car.index()] = car;
        for (gap, u, a0) in
            [(60.0, 5.0, 0.0), (60.0, 5.0, -4.0), (150.0, 15.0, 1.0), (8.0, 2.0, -6.0), (200.0, 24.0, 0.0)]
        {
            let t = m.earliest_time_from_s(gap, u, Some(a0), ThreatClass::Car);
            let truth = integrate(gap, u, a0, &car, 25.0);
            assert!((t - truth).abs() < 0.01, "gap {gap} from {u} m/s at {a0} m/s²: {t} vs {truth}");
            // Never later than the bound from now on (jerk only ever delays), and later when
            // the car starts below the bound.
            assert!(t >= m.earliest_time_s(gap, u, ThreatClass::Car) - 1e-9);
        }
        // A car braking at 4 m/s² needs 0.7 s to be back at full throttle: 60 m from 5 m/s take
        // visibly longer than with the bound from now on.
        assert!(
            m.earliest_time_from_s(60.0, 5.0, Some(-4.0), ThreatClass::Car)
                > m.earliest_time_s(60.0, 5.0, ThreatClass::Car) + 0.3
        );
    }
}
