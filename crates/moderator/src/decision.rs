//! The SAFE/DANGER state machine (seed paper §IV, with a fail-safe the paper does not have).
//!
//! - SAFE → DANGER (STOP) when a local road user signals a merge and some fused object in the
//!   manoeuvre's conflict directions will be inside the ZoD within the request's horizon
//!   (t_enter ≤ horizon, [`crate::manoeuvre`]: the clearing time plus the robot's reach and
//!   gesture; the seed paper's single τ_th), or when the perception inputs are stale while a
//!   merge is signalled (fail-safe: a stopped robot is safe, one waving a car into traffic it
//!   cannot see is not).
//! - DANGER holds STOP while any such object is inside or about to enter, re-evaluated every
//!   cycle (with the last request's manoeuvre once the signal lapses), and while the fail-safe
//!   condition lasts.
//! - DANGER → SAFE (PASS) after the danger has been gone for `hold_down` (no flapping), or at
//!   once when every object that made the danger is still seen and now never enters (it has
//!   passed the zone or turned away: nothing flickers there).

use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::manoeuvre::Directions;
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

/// What this cycle's merge request needs: the horizon and the directions whose traffic
/// its path crosses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Request {
    pub horizon_s: f64,
    pub directions: Directions,
}

impl Request {
    /// Whether `o` makes a danger for this request: in its directions and inside or entering
    /// within the horizon.
    pub fn threatened_by(&self, o: &FusedObject) -> bool {
        self.directions.includes(o.conflict_direction) && o.t_enter_s.is_some_and(|t| t <= self.horizon_s)
    }
}

pub struct DecisionMachine {
    cfg: DecisionConfig,
    /// The request of the last cycle that had one: a STOP holds for it after the signal lapses.
    last_request: Option<Request>,
    state: State,
    danger_cleared_at: Option<Instant>,
    /// The objects that made the danger in the last cycle that had one.
    last_threats: Vec<crate::world::ObjectKey>,
}

impl DecisionMachine {
    pub fn new(cfg: DecisionConfig) -> Self {
        Self { cfg, last_request: None, state: State::Safe, danger_cleared_at: None, last_threats: Vec::new() }
    }

    pub fn state(&self) -> State {
        self.state
    }

    /// One cycle. `request`: the merge signalled now (None = none); `last_cpm` is the
    /// measurement instant of the freshest CPM (None = never).
    pub fn step(
        &mut self,
        now: Instant,
        objects: &[FusedObject],
        request: Option<Request>,
        last_cpm: Option<Instant>,
    ) -> Outcome {
        let merge = request.is_some();
        if request.is_some() {
            self.last_request = request;
        }
        // Without a request (before the first, or after one lapsed) a STOP is judged for the
        // last request, and with none ever, for every direction at once.
        let req = self.last_request.unwrap_or(Request { horizon_s: 0.0, directions: Directions::BOTH });
        // An approach open beyond what the poles perceive is a threat to a merge asked for
        // now; once no one asks, it holds no STOP (the next request meets it again at once).
        let counts = |o: &FusedObject| merge || !matches!(o.key, crate::world::ObjectKey::OpenEnd { .. });
        let threat = objects
            .iter()
            .filter(|o| counts(o) && req.threatened_by(o))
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
                        self.note_threats(objects, &req, false);
                        return Outcome { state: State::Danger, decision: Decision::Stop, reason: threat_reason(o) };
                    }
                    if fail_safe {
                        self.enter_danger();
                        self.last_threats.clear();
                        return Outcome { state: State::Danger, decision: Decision::Stop, reason: stale_reason() };
                    }
                }
                let reason = if merge {
                    format!("merge signalled, no object enters the ZoD within the {:.1} s horizon", req.horizon_s)
                } else {
                    "no merge signalled".into()
                };
                Outcome { state: State::Safe, decision: Decision::Hold, reason }
            }
            State::Danger => {
                let danger = threat.is_some() || fail_safe;
                if danger {
                    self.danger_cleared_at = None;
                    self.note_threats(objects, &req, fail_safe);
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
    fn note_threats(&mut self, objects: &[FusedObject], req: &Request, fail_safe: bool) {
        self.last_threats.clear();
        if !fail_safe {
            self.last_threats.extend(objects.iter().filter(|o| req.threatened_by(o)).map(|o| o.key));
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
        crate::world::ObjectKey::OpenEnd { direction } => format!(
            "the approach {} the zone, perceived only to x {:.0} m (a road user beyond it at the envelope's speed)",
            if direction > 0 { "before" } else { "after" },
            o.x_m
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::{ObjectKey, ZoneOfDanger};

    fn cfg() -> DecisionConfig {
        DecisionConfig { hold_down: Duration::from_millis(500), stale_after: Duration::from_secs(1) }
    }

    /// The seed paper's request: 5 s, both directions.
    const REQ: Option<Request> = Some(Request { horizon_s: 5.0, directions: Directions::BOTH });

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
            conflict_direction: Some(v.signum()),
        }
    }

    #[test]
    fn every_transition() {
        let mut m = DecisionMachine::new(cfg());
        let t0 = Instant::now();
        let fresh = Some(t0);
        // SAFE, no merge: hold even with a threat.
        assert_eq!(m.step(t0, &[obj(-60.0, 10.0)], None, fresh).decision, Decision::Hold);
        // Merge, threat beyond τ (t_enter 6.5 s): stay SAFE.
        let o = m.step(t0, &[obj(-90.0, 10.0)], REQ, fresh);
        assert_eq!((o.state, o.decision), (State::Safe, Decision::Hold));
        // Merge, t_enter 3.5 s ≤ τ: STOP.
        let o = m.step(t0, &[obj(-60.0, 10.0)], REQ, fresh);
        assert_eq!((o.state, o.decision), (State::Danger, Decision::Stop));
        assert!(o.reason.contains("enters the ZoD in 3.50 s"), "{}", o.reason);
        // Inside the zone, merge gone: keep holding STOP.
        let o = m.step(t0 + Duration::from_secs(4), &[obj(0.0, 10.0)], None, Some(t0 + Duration::from_secs(4)));
        assert_eq!((o.state, o.decision), (State::Danger, Decision::Hold));
        assert!(o.reason.contains("inside"));
        // The object is no longer seen: hold-down first, then PASS.
        let t1 = t0 + Duration::from_secs(7);
        let o = m.step(t1, &[], None, Some(t1));
        assert_eq!((o.state, o.decision), (State::Danger, Decision::Hold));
        let o = m.step(t1 + Duration::from_millis(600), &[obj(46.0, 10.0)], None, Some(t1));
        assert_eq!((o.state, o.decision), (State::Safe, Decision::Pass));
    }

    #[test]
    fn a_threat_that_has_passed_clears_at_once() {
        let mut m = DecisionMachine::new(cfg());
        let t0 = Instant::now();
        assert_eq!(m.step(t0, &[obj(-40.0, 10.0)], REQ, Some(t0)).decision, Decision::Stop);
        let t = t0 + Duration::from_secs(7);
        // Still seen, beyond the far edge and receding: nothing left to flicker.
        let o = m.step(t, &[obj(30.0, 10.0)], REQ, Some(t));
        assert_eq!((o.state, o.decision), (State::Safe, Decision::Pass), "{}", o.reason);
        // A fail-safe STOP always holds down.
        let mut m = DecisionMachine::new(cfg());
        m.step(t0, &[], REQ, None);
        assert_eq!(
            m.step(t0 + Duration::from_millis(100), &[obj(30.0, 10.0)], REQ, Some(t0 + Duration::from_millis(100)))
                .decision,
            Decision::Hold
        );
    }

    #[test]
    fn noisy_threat_does_not_flap() {
        let mut m = DecisionMachine::new(cfg());
        let t0 = Instant::now();
        m.step(t0, &[obj(-30.0, 10.0)], REQ, Some(t0));
        // The object flickers out of the fused set for 300 ms (< hold-down): no PASS.
        for i in 1..=3 {
            let t = t0 + Duration::from_millis(100 * i);
            assert_ne!(m.step(t, &[], REQ, Some(t)).decision, Decision::Pass);
        }
        let t = t0 + Duration::from_millis(400);
        assert_eq!(m.step(t, &[obj(-26.0, 10.0)], REQ, Some(t)).state, State::Danger);
    }

    #[test]
    fn fail_safe_stops_on_stale_perception_and_releases_when_fresh() {
        let mut m = DecisionMachine::new(cfg());
        let t0 = Instant::now();
        // Never had a CPM, merge signalled: STOP.
        let o = m.step(t0, &[], REQ, None);
        assert_eq!(o.decision, Decision::Stop);
        assert!(o.reason.contains("fail-safe"));
        // CPMs resume (fresh, empty road): hold-down, then PASS.
        m.step(t0 + Duration::from_millis(100), &[], REQ, Some(t0 + Duration::from_millis(100)));
        let o = m.step(t0 + Duration::from_millis(700), &[], REQ, Some(t0 + Duration::from_millis(650)));
        assert_eq!(o.decision, Decision::Pass);
        // CPMs stop for 1.2 s while merging: STOP again.
        let o = m.step(t0 + Duration::from_millis(1900), &[], REQ, Some(t0 + Duration::from_millis(650)));
        assert_eq!(o.decision, Decision::Stop);
        assert!(o.reason.contains("no CPM for 1.25 s"), "{}", o.reason);
        // Stale without merge is no reason to stop.
        let mut m = DecisionMachine::new(cfg());
        assert_eq!(m.step(t0, &[], None, None).decision, Decision::Hold);
    }

    #[test]
    fn a_request_sees_only_its_directions_and_its_horizon() {
        let t0 = Instant::now();
        // A right turn joining the +x lane with a 4.8 s horizon: a −x car 3.5 s away is no
        // threat to it, a +x car 4.5 s away is; the same +x car is none for a 4 s horizon.
        let right_turn = Request { horizon_s: 4.8, directions: Directions::only(1.0) };
        let right = Some(right_turn);
        let mut m = DecisionMachine::new(cfg());
        assert_eq!(m.step(t0, &[obj(60.0, -10.0)], right, Some(t0)).state, State::Safe);
        assert_eq!(m.step(t0, &[obj(-70.0, 10.0)], right, Some(t0)).decision, Decision::Stop);
        let mut m = DecisionMachine::new(cfg());
        let short = Some(Request { horizon_s: 4.0, ..right_turn });
        assert_eq!(m.step(t0, &[obj(-70.0, 10.0)], short, Some(t0)).state, State::Safe);
        // Unknown direction (stopped, or an unbounded speed): it counts for every request.
        let mut unknown = obj(-40.0, 10.0);
        unknown.conflict_direction = None;
        assert_eq!(m.step(t0, &[unknown], short, Some(t0)).decision, Decision::Stop);
    }

    #[test]
    fn an_open_approach_holds_stop_only_while_a_merge_is_asked_for() {
        let t0 = Instant::now();
        let open = FusedObject {
            key: ObjectKey::OpenEnd { direction: 1 },
            x_m: -40.0,
            v_mps: Some(20.0),
            t_enter_s: Some(0.75),
            t_exit_s: None,
            inside: false,
            hypothesis: true,
            conflict_direction: Some(1.0),
        };
        let mut m = DecisionMachine::new(cfg());
        let o = m.step(t0, std::slice::from_ref(&open), REQ, Some(t0));
        assert_eq!(o.decision, Decision::Stop);
        assert!(o.reason.contains("perceived only to x -40 m"), "{}", o.reason);
        // The request lapses: the open approach alone releases after the hold-down.
        let t = t0 + Duration::from_millis(100);
        assert_eq!(m.step(t, std::slice::from_ref(&open), None, Some(t)).state, State::Danger);
        let t = t0 + Duration::from_millis(700);
        assert_eq!(m.step(t, std::slice::from_ref(&open), None, Some(t)).decision, Decision::Pass);
    }
}
