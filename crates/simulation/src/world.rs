//! The one world model of every simulated world: road users that move along the main road,
//! each with its own kinematics ([`Motion`]) from the moment it appears. The campaign draws
//! them from a seed ([`crate::campaign::Scenario::sample`]); the seed-paper run
//! ([`crate::simulate`]) places its one car from its scenario file. Each world decides what its
//! pole sees of them ([`crate::pole`]) and which of them send CAMs.

use serde::{Deserialize, Serialize};
use v2x::cpm::ObjectClassKind;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Kind {
    Car,
    Truck,
    Motorcycle,
    Cyclist,
}

impl Kind {
    pub fn class(self) -> ObjectClassKind {
        match self {
            Kind::Car => ObjectClassKind::PASSENGER_CAR,
            Kind::Truck => ObjectClassKind::HEAVY_TRUCK,
            Kind::Motorcycle => ObjectClassKind::MOTORCYCLE,
            Kind::Cyclist => ObjectClassKind::BICYCLIST,
        }
    }
}

/// How a road user moves after it appears.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "motion", rename_all = "snake_case")]
pub enum Motion {
    Cruise,
    /// Brakes at `decel_mps2` from `brake_at_s` (after it appeared) and stops.
    BrakeToStop {
        brake_at_s: f64,
        decel_mps2: f64,
    },
    /// Accelerates from `from_s` (after it appeared) to its top speed: at `accel_mps2`, and
    /// above `power_w_per_kg / accel_mps2` at what its power allows, a = P/v (a four-wheeled
    /// vehicle; absent = no power limit).
    Accelerate {
        accel_mps2: f64,
        top_speed_mps: f64,
        from_s: f64,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        power_w_per_kg: Option<f64>,
    },
    /// A trip from rest to rest (the seed paper's car): a trapezoid speed profile with ramps of
    /// `ramp_s` and a cruise speed that covers `distance_m` in `drive_s`.
    Trip {
        distance_m: f64,
        drive_s: f64,
        ramp_s: f64,
    },
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RoadUser {
    pub id: u16,
    pub kind: Kind,
    /// +1 drives east (towards growing x), −1 west.
    pub direction: f64,
    /// Along-road position when it appears (the campaign: relative to the robot; the seed run:
    /// from the road's first point), and when (s).
    pub x0_m: f64,
    pub appears_s: f64,
    pub speed_mps: f64,
    pub motion: Motion,
    /// Connected: sends CAMs at this rate.
    pub cam_hz: Option<f64>,
    /// Offset of its CAM phase (s).
    pub cam_phase_s: f64,
}

impl RoadUser {
    /// True along-road position and signed speed at `t`, or `None` before it appears.
    pub fn state(&self, t: f64) -> Option<(f64, f64)> {
        let tau = t - self.appears_s;
        if tau < 0.0 {
            return None;
        }
        let v0 = self.speed_mps;
        let (d, v) = match self.motion {
            Motion::Cruise => (v0 * tau, v0),
            Motion::Accelerate { accel_mps2: a, top_speed_mps: top, from_s, power_w_per_kg } => {
                let ta = tau - from_s;
                if ta <= 0.0 {
                    (v0 * tau, v0)
                } else {
                    let (d, v) = accelerate(v0, a, power_w_per_kg.unwrap_or(f64::INFINITY), top, ta);
                    (v0 * from_s + d, v)
                }
            }
            Motion::BrakeToStop { brake_at_s: tb, decel_mps2: b } => {
                if tau <= tb {
                    (v0 * tau, v0)
                } else {
                    let tr = (tau - tb).min(v0 / b);
                    (v0 * tb + v0 * tr - 0.5 * b * tr * tr, (v0 - b * tr).max(0.0))
                }
            }
            Motion::Trip { distance_m, drive_s, ramp_s } => trip_progress(distance_m, drive_s, ramp_s, tau),
        };
        Some((self.x0_m + self.direction * d, self.direction * v))
    }
}

impl RoadUser {
    /// True acceleration along its direction of travel at `t` (m/s²; a central difference of
    /// the true speed over 1 ms, so every motion has it the same way).
    pub fn accel(&self, t: f64) -> Option<f64> {
        let h = 1e-3;
        let (_, v1) = self.state(t + h)?;
        let v0 = self.state((t - h).max(self.appears_s)).map_or(v1, |(_, v)| v);
        let dt = t + h - (t - h).max(self.appears_s);
        Some((v1.abs() - v0.abs()) / dt.max(1e-9))
    }
}

/// Distance and speed `t` seconds after a road user at `v0` began to accelerate: constant
/// `a` while a·v ≤ P, then constant power P (m v dv/dt = P m: v² = v₁² + 2P t, distance
/// (v³ − v₁³)/3P), capped at `top`.
fn accelerate(v0: f64, a: f64, power: f64, top: f64, t: f64) -> (f64, f64) {
    if v0 >= top {
        return (v0 * t, v0);
    }
    let v1 = (power / a).clamp(v0, top);
    let t1 = (v1 - v0) / a;
    if t <= t1 {
        return (v0 * t + 0.5 * a * t * t, v0 + a * t);
    }
    let d1 = v0 * t1 + 0.5 * a * t1 * t1;
    let t2 = if power.is_finite() { (top * top - v1 * v1) / (2.0 * power) } else { 0.0 };
    if t - t1 <= t2 {
        let v = (v1 * v1 + 2.0 * power * (t - t1)).sqrt();
        return (d1 + (v.powi(3) - v1.powi(3)) / (3.0 * power), v);
    }
    let d2 = if power.is_finite() { (top.powi(3) - v1.powi(3)) / (3.0 * power) } else { 0.0 };
    (d1 + d2 + top * (t - t1 - t2), top)
}

/// Distance driven and speed `tau` seconds into a [`Motion::Trip`]: accelerate over `ramp_s`,
/// cruise, brake over `ramp_s` to a stop after `distance_m` in `drive_s`.
fn trip_progress(distance_m: f64, drive_s: f64, ramp_s: f64, tau: f64) -> (f64, f64) {
    let (r, d) = (ramp_s, drive_s);
    let v_max = distance_m / (d - r); // area of the trapezoid = v (d − r)
    let a = if r > 0.0 { v_max / r } else { f64::INFINITY };
    if tau <= 0.0 {
        (0.0, 0.0)
    } else if tau < r {
        (0.5 * a * tau * tau, a * tau)
    } else if tau <= d - r {
        (0.5 * v_max * r + v_max * (tau - r), v_max)
    } else if tau < d {
        let tb = d - tau;
        (distance_m - 0.5 * a * tb * tb, a * tb)
    } else {
        (distance_m, 0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trajectories_follow_their_motion() {
        let u = RoadUser {
            id: 1,
            kind: Kind::Car,
            direction: 1.0,
            x0_m: -100.0,
            appears_s: 1.0,
            speed_mps: 10.0,
            motion: Motion::Cruise,
            cam_hz: None,
            cam_phase_s: 0.0,
        };
        assert_eq!(u.state(0.5), None);
        assert_eq!(u.state(3.0), Some((-80.0, 10.0)));
        let b = RoadUser { motion: Motion::BrakeToStop { brake_at_s: 5.0, decel_mps2: 5.0 }, ..u.clone() };
        // 50 m cruising, then 10 m of braking: stops at −40 m.
        let (x, v) = b.state(20.0).unwrap();
        assert!((x + 40.0).abs() < 1e-9 && v == 0.0);
        let a = RoadUser {
            motion: Motion::Accelerate { accel_mps2: 2.0, top_speed_mps: 20.0, from_s: 1.0, power_w_per_kg: None },
            direction: -1.0,
            x0_m: 100.0,
            ..u.clone()
        };
        // 1 s cruising (10 m), 5 s accelerating to 20 m/s (75 m), 1 s at 20 m/s.
        let (x, v) = a.state(8.0).unwrap();
        assert!((x - (100.0 - 105.0)).abs() < 1e-9 && (v + 20.0).abs() < 1e-9, "{x} {v}");
        // With 30 W/kg: 2 m/s² up to 15 m/s (2.5 s, 31.25 m), then v² grows by 60 m²/s² per
        // second: 20 m/s after a further 175/60 s, over (8000 − 3375)/90 m.
        let p = RoadUser {
            motion: Motion::Accelerate {
                accel_mps2: 2.0,
                top_speed_mps: 20.0,
                from_s: 0.0,
                power_w_per_kg: Some(30.0),
            },
            direction: 1.0,
            x0_m: 0.0,
            appears_s: 0.0,
            ..u
        };
        let t_top = 2.5 + 175.0 / 60.0;
        let (x, v) = p.state(t_top).unwrap();
        assert!((x - (31.25 + 4625.0 / 90.0)).abs() < 1e-9 && (v - 20.0).abs() < 1e-9, "{x} {v}");
        let (_, v_mid) = p.state(2.5 + 1.0).unwrap();
        assert!((v_mid - (225.0_f64 + 60.0).sqrt()).abs() < 1e-9);
    }

    #[test]
    fn a_trip_covers_its_distance_in_its_time() {
        // The seed paper's car: 185.5 m in 19.82 s.
        let u = RoadUser {
            id: 1,
            kind: Kind::Car,
            direction: 1.0,
            x0_m: 10.0,
            appears_s: 0.0,
            speed_mps: 0.0,
            motion: Motion::Trip { distance_m: 185.5, drive_s: 19.82, ramp_s: 2.0 },
            cam_hz: Some(2.0),
            cam_phase_s: 0.0,
        };
        let (x_end, v_end) = u.state(19.82).unwrap();
        assert!((x_end - 195.5).abs() < 1e-9 && v_end.abs() < 1e-9);
        let (x_mid, _) = u.state(9.91).unwrap();
        assert!((x_mid - 102.75).abs() < 1e-6, "symmetric profile: half way at half time ({x_mid})");
        assert_eq!(u.state(30.0), Some((195.5, 0.0)));
    }

    #[test]
    fn the_robots_worst_case_is_no_later_than_a_vehicle_on_the_envelope() {
        // Two implementations of one physics: the truth integrates position over time, the
        // robot inverts it (time to cover a gap). A car driving exactly the robot's envelope
        // (3 m/s², 40 W/kg, capped at 33 m/s) must not reach any gap before the robot says it
        // can, and must reach it no later either (the bound is tight, not just safe).
        use moderator::zone::{ThreatClass, ThreatModel};
        let car = moderator::zone::ClassBounds {
            max_accel_mps2: 3.0,
            max_specific_power_w_per_kg: 40.0,
            max_jerk_mps3: f64::INFINITY,
            max_speed_mps: f64::INFINITY,
        };
        let m = ThreatModel { unknown_speed_mps: 33.0, max_speed_mps: 33.0, ..ThreatModel::CONSTANT_VELOCITY }
            .with(ThreatClass::Car, car)
            .with(ThreatClass::Motorcycle, moderator::zone::ClassBounds::accel(3.0));
        for v0 in [0.0, 5.0, 13.0, 20.0, 32.0] {
            let u = RoadUser {
                id: 1,
                kind: Kind::Car,
                direction: 1.0,
                x0_m: 0.0,
                appears_s: 0.0,
                speed_mps: v0,
                motion: Motion::Accelerate {
                    accel_mps2: 3.0,
                    top_speed_mps: 33.0,
                    from_s: 0.0,
                    power_w_per_kg: Some(40.0),
                },
                cam_hz: None,
                cam_phase_s: 0.0,
            };
            for gap in [1.0, 10.0, 40.0, 120.0, 300.0] {
                let t_robot = m.earliest_time_s(gap, v0, ThreatClass::Car);
                let (x, _) = u.state(t_robot).unwrap();
                assert!(
                    (x - gap).abs() < 1e-6 * gap.max(1.0),
                    "v0 {v0} gap {gap}: the car is at {x} m at the robot's {t_robot} s"
                );
            }
        }
        // A motorcycle (no power bound) gets there sooner than a car from 20 m/s.
        assert!(
            m.earliest_time_s(100.0, 20.0, ThreatClass::Motorcycle) < m.earliest_time_s(100.0, 20.0, ThreatClass::Car)
        );
    }
}
