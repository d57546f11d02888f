//! The SAFE/DANGER state machine (seed paper §IV, with a fail-safe the paper does not have).
//!
//! - SAFE → DANGER (STOP) when a local road user signals a merge and some fused object will be
//!   inside the ZoD within τ_th (t_enter ≤ τ_th), or when the perception inputs are stale while
//!   a merge is signalled (fail-safe: a stopped robot is safe, one waving a car into traffic it
//!   cannot see is not).
//! - DANGER holds STOP while any object is inside or about to enter (t_enter ≤ τ_th), re-
//!   evaluated every cycle, and while the fail-safe condition lasts.
//! - DANGER → SAFE (PASS) after the danger has been gone for `hold_down` (no flapping), or at
//!   once when every object that made the danger is still seen and now never enters (it has
//!   passed the zone or turned away: nothing flickers there).

use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::world::FusedObject;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "UPPERCASE")]
pub enum State {
    Safe,
    Danger,
}

/// What the robot does this cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "UPPERCASE")]
pub enum Decision {
    /// Move to the lane centre and show the stop sign (on entering DANGER).
    Stop,
    /// Arms neutral, step back (on returning to SAFE).
    Pass,
    /// Keep doing what it does.
    Hold,
}

#[derive(Debug, Clone)]
pub struct DecisionConfig {
    pub tau_th: Duration,
    pub hold_down: Duration,
    /// No CPM measured within this = perception stale (its age counts from the CPM's
    /// reference time, so network delay counts too).
    pub stale_after: Duration,
}

#[derive(Debug, Clone, Serialize)]
pub struct Outcome {
    pub state: State,
    pub decision: Decision,
    pub reason: String,
}

pub struct DecisionMachine {
    cfg: DecisionConfig,
    state: State,
    danger_cleared_at: Option<Instant>,
    /// The objects that made the danger in the last cycle that had one.
    last_threats: Vec<crate::world::ObjectKey>,
}

impl DecisionMachine {
    pub fn new(cfg: DecisionConfig) -> Self {
        Self { cfg, state: State::Safe, danger_cleared_at: None, last_threats: Vec::new() }
    }

    pub fn state(&self) -> State {
        self.state
    }

    /// One cycle. `last_cpm` is the measurement instant of the freshest CPM (None = never).
    pub fn step(&mut self, now: Instant, objects: &[FusedObject], merge: bool, last_cpm: Option<Instant>) -> Outcome {
        let tau = self.cfg.tau_th.as_secs_f64();
        let threat = objects
            .iter()
            .filter(|o| o.t_enter_s.is_some_and(|t| t <= tau))
            .min_by(|a, b| a.t_enter_s.unwrap_or(f64::MAX).total_cmp(&b.t_enter_s.unwrap_or(f64::MAX)));
        let stale_for = last_cpm.map(|t| now.saturating_duration_since(t));
        let stale = stale_for.is_none_or(|d| d > self.cfg.stale_after);
        let fail_safe = merge && stale;
        let threat_reason = |o: &FusedObject| {
            if o.inside {
                format!(
                    "{} inside the ZoD (x {:.1} m, v {}, exits in {})",
                    key_name(o),
                    o.x_m,
                    fmt_speed(o.v_mps),
                    fmt_opt(o.t_exit_s)
                )
            } else {
                format!(
                    "{} enters the ZoD in {:.2} s (x {:.1} m, v {})",
                    key_name(o),
                    o.t_enter_s.unwrap_or(f64::NAN),
                    o.x_m,
                    fmt_speed(o.v_mps)
                )
            }
        };
        let limit_s = self.cfg.stale_after.as_secs_f64();
        let stale_reason = || match stale_for {
            Some(d) => format!(
                "fail-safe: no CPM for {:.2} s (limit {limit_s:.2} s) while a merge is signalled",
                d.as_secs_f64()
            ),
            None => "fail-safe: no CPM received yet while a merge is signalled".to_string(),
        };
        match self.state {
            State::Safe => {
                if merge {
                    if let Some(o) = threat {
                        self.enter_danger();
                        self.note_threats(objects, tau, false);
                        return Outcome { state: State::Danger, decision: Decision::Stop, reason: threat_reason(o) };
                    }
                    if fail_safe {
                        self.enter_danger();
                        self.last_threats.clear();
                        return Outcome { state: State::Danger, decision: Decision::Stop, reason: stale_reason() };
                    }
                }
                let reason = if merge {
                    "merge signalled, no object enters the ZoD within τ_th".into()
                } else {
                    "no merge signalled".into()
                };
                Outcome { state: State::Safe, decision: Decision::Hold, reason }
            }
            State::Danger => {
                let danger = threat.is_some() || fail_safe;
                if danger {
                    self.danger_cleared_at = None;
                    self.note_threats(objects, tau, fail_safe);
                    let reason = threat.map_or_else(stale_reason, threat_reason);
                    return Outcome { state: State::Danger, decision: Decision::Hold, reason };
                }
                // The hold-down is against flicker (a threat that vanishes or whose entry time
                // jitters around τ_th). When every object that made the danger is still seen and
                // now never enters — it has passed, or turned away — the zone is clear at once.
                if self.danger_cleared_at.is_none() && self.threats_have_passed(objects) {
                    self.state = State::Safe;
                    self.last_threats.clear();
                    return Outcome {
                        state: State::Safe,
                        decision: Decision::Pass,
                        reason: "ZoD clear: every threat has passed".into(),
                    };
                }
                let cleared = *self.danger_cleared_at.get_or_insert(now);
                if now.saturating_duration_since(cleared) >= self.cfg.hold_down {
                    self.state = State::Safe;
                    self.danger_cleared_at = None;
                    return Outcome { state: State::Safe, decision: Decision::Pass, reason: "ZoD clear".into() };
                }
                Outcome { state: State::Danger, decision: Decision::Hold, reason: "ZoD clear, holding down".into() }
            }
        }
    }

    fn enter_danger(&mut self) {
        self.state = State::Danger;
        self.danger_cleared_at = None;
    }

    /// Remembers which objects make this cycle's danger (none when the fail-safe does).
    fn note_threats(&mut self, objects: &[FusedObject], tau: f64, fail_safe: bool) {
        self.last_threats.clear();
        if !fail_safe {
            self.last_threats.extend(objects.iter().filter(|o| o.t_enter_s.is_some_and(|t| t <= tau)).map(|o| o.key));
        }
    }

    fn threats_have_passed(&self, objects: &[FusedObject]) -> bool {
        !self.last_threats.is_empty()
            && self
                .last_threats
                .iter()
                .all(|k| objects.iter().any(|o| o.key == *k && o.t_enter_s.is_none() && !o.inside))
    }
}

fn fmt_speed(v: Option<f64>) -> String {
    v.map_or("unknown".into(), |v| format!("{v:.1} m/s"))
}

fn fmt_opt(t: Option<f64>) -> String {
    t.map_or("never".into(), |t| format!("{t:.2} s"))
}

fn key_name(o: &FusedObject) -> String {
    match o.key {
        crate::world::ObjectKey::V2x { station_id } => format!("V2X station {station_id}"),
        crate::world::ObjectKey::Camera { pole, object_id } => format!("camera object {object_id} of pole {pole}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::{ObjectKey, ZoneOfDanger};

    fn cfg() -> DecisionConfig {
        DecisionConfig {
            tau_th: Duration::from_secs(5),
            hold_down: Duration::from_millis(500),
            stale_after: Duration::from_secs(1),
        }
    }

    fn obj(x: f64, v: f64) -> FusedObject {
        let z = ZoneOfDanger::around(0.0, 50.0);
        let t = z.timing(x, v);
        FusedObject {
            key: ObjectKey::V2x { station_id: 1 },
            x_m: x,
            v_mps: Some(v),
            t_enter_s: t.t_enter_s,
            t_exit_s: t.t_exit_s,
            inside: z.contains(x),
            hypothesis: false,
        }
    }

    #[test]
    fn every_transition() {
        let mut m = DecisionMachine::new(cfg());
        let t0 = Instant::now();
        let fresh = Some(t0);
        // SAFE, no merge: hold even with a threat.
        assert_eq!(m.step(t0, &[obj(-60.0, 10.0)], false, fresh).decision, Decision::Hold);
        // Merge, threat beyond τ (t_enter 6.5 s): stay SAFE.
        let o = m.step(t0, &[obj(-90.0, 10.0)], true, fresh);
        assert_eq!((o.state, o.decision), (State::Safe, Decision::Hold));
        // Merge, t_enter 3.5 s ≤ τ: STOP.
        let o = m.step(t0, &[obj(-60.0, 10.0)], true, fresh);
        assert_eq!((o.state, o.decision), (State::Danger, Decision::Stop));
        assert!(o.reason.contains("enters the ZoD in 3.50 s"), "{}", o.reason);
        // Inside the zone, merge gone: keep holding STOP.
        let o = m.step(t0 + Duration::from_secs(4), &[obj(0.0, 10.0)], false, Some(t0 + Duration::from_secs(4)));
        assert_eq!((o.state, o.decision), (State::Danger, Decision::Hold));
        assert!(o.reason.contains("inside"));
        // The object is no longer seen: hold-down first, then PASS.
        let t1 = t0 + Duration::from_secs(7);
        let o = m.step(t1, &[], false, Some(t1));
        assert_eq!((o.state, o.decision), (State::Danger, Decision::Hold));
        let o = m.step(t1 + Duration::from_millis(600), &[obj(46.0, 10.0)], false, Some(t1));
        assert_eq!((o.state, o.decision), (State::Safe, Decision::Pass));
    }

    #[test]
    fn a_threat_that_has_passed_clears_at_once() {
        let mut m = DecisionMachine::new(cfg());
        let t0 = Instant::now();
        assert_eq!(m.step(t0, &[obj(-40.0, 10.0)], true, Some(t0)).decision, Decision::Stop);
        let t = t0 + Duration::from_secs(7);
        // Still seen, beyond the far edge and receding: nothing left to flicker.
        let o = m.step(t, &[obj(30.0, 10.0)], true, Some(t));
        assert_eq!((o.state, o.decision), (State::Safe, Decision::Pass), "{}", o.reason);
        // A fail-safe STOP always holds down.
        let mut m = DecisionMachine::new(cfg());
        m.step(t0, &[], true, None);
        assert_eq!(
            m.step(t0 + Duration::from_millis(100), &[obj(30.0, 10.0)], true, Some(t0 + Duration::from_millis(100)))
                .decision,
            Decision::Hold
        );
    }

    #[test]
    fn noisy_threat_does_not_flap() {
        let mut m = DecisionMachine::new(cfg());
        let t0 = Instant::now();
        m.step(t0, &[obj(-30.0, 10.0)], true, Some(t0));
        // The object flickers out of the fused set for 300 ms (< hold-down): no PASS.
        for i in 1..=3 {
            let t = t0 + Duration::from_millis(100 * i);
            assert_ne!(m.step(t, &[], true, Some(t)).decision, Decision::Pass);
        }
        let t = t0 + Duration::from_millis(400);
        assert_eq!(m.step(t, &[obj(-26.0, 10.0)], true, Some(t)).state, State::Danger);
    }

    #[test]
    fn fail_safe_stops_on_stale_perception_and_releases_when_fresh() {
        let mut m = DecisionMachine::new(cfg());
        let t0 = Instant::now();
        // Never had a CPM, merge signalled: STOP.
        let o = m.step(t0, &[], true, None);
        assert_eq!(o.decision, Decision::Stop);
        assert!(o.reason.contains("fail-safe"));
        // CPMs resume (fresh, empty road): hold-down, then PASS.
        m.step(t0 + Duration::from_millis(100), &[], true, Some(t0 + Duration::from_millis(100)));
        let o = m.step(t0 + Duration::from_millis(700), &[], true, Some(t0 + Duration::from_millis(650)));
        assert_eq!(o.decision, Decision::Pass);
        // CPMs stop for 1.2 s while merging: STOP again.
        let o = m.step(t0 + Duration::from_millis(1900), &[], true, Some(t0 + Duration::from_millis(650)));
        assert_eq!(o.decision, Decision::Stop);
        assert!(o.reason.contains("no CPM for 1.25 s"), "{}", o.reason);
        // Stale without merge is no reason to stop.
        let mut m = DecisionMachine::new(cfg());
        assert_eq!(m.step(t0, &[], false, None).decision, Decision::Hold);
    }
}
