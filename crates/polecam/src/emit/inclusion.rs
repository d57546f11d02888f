//! Which perceived objects a CPM carries: every object every cycle (`"all"`, TS 103 324 V2.1.1
//! object inclusion configuration 0), or the standard's inclusion rules (`"etsi"`, §6.1.2.3).

use std::collections::HashMap;

use serde::Deserialize;
use v2x::cpm::{ObjectClassKind, PerceivedObjectReport};
use v2x::TimestampIts;

/// `[cpm] object_inclusion`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ObjectInclusion {
    /// Every object in every CPM: the receiver never has to carry an object between CPMs.
    #[default]
    All,
    /// TS 103 324 V2.1.1 §6.1.2.3: an object goes into a CPM when it is new, or since it was
    /// last included its position moved more than 4 m, its ground speed changed by more than
    /// 0.5 m/s, its velocity's direction by more than 4°, or 1 s passed (T_GenCpmMax); a VRU
    /// (person, cyclist) when 500 ms passed.
    Etsi,
}

/// §6.1.2.3's thresholds.
pub const MIN_POSITION_CHANGE_M: f64 = 4.0;
pub const MIN_GROUND_SPEED_CHANGE_MPS: f64 = 0.5;
pub const MIN_HEADING_CHANGE_DEG: f64 = 4.0;
pub const T_GEN_CPM_MAX_MS: u64 = 1000;
pub const VRU_INCLUSION_INTERVAL_MS: u64 = 500;

/// An object as it was last sent.
#[derive(Debug, Clone, Copy)]
struct Sent {
    at_ms: u64,
    x_m: f64,
    y_m: f64,
    velocity: Option<(f64, f64)>,
}

/// The state the rules need across cycles: what each object id looked like when last sent.
#[derive(Debug, Default)]
pub struct InclusionState {
    last: HashMap<u16, Sent>,
}

impl InclusionState {
    /// Keeps in `objects` those the rule includes in a CPM with reference time `reference`,
    /// and remembers them as sent; forgets ids no longer reported. Returns how many were
    /// left out.
    pub fn apply(
        &mut self,
        rule: ObjectInclusion,
        reference: TimestampIts,
        objects: &mut Vec<PerceivedObjectReport>,
    ) -> usize {
        if rule == ObjectInclusion::All {
            return 0;
        }
        let before = objects.len();
        objects.retain(|o| due(self.last.get(&o.object_id), o, reference.0));
        self.last.retain(|id, s| {
            objects.iter().any(|o| o.object_id == *id) || reference.0.saturating_sub(s.at_ms) < 10 * T_GEN_CPM_MAX_MS
        });
        for o in objects.iter() {
            self.last
                .insert(o.object_id, Sent { at_ms: reference.0, x_m: o.x_m, y_m: o.y_m, velocity: o.velocity_mps });
        }
        before - objects.len()
    }
}

fn is_vru(class: ObjectClassKind) -> bool {
    matches!(class, ObjectClassKind::Pedestrian(_) | ObjectClassKind::Bicyclist(_))
}

/// §6.1.2.3 for one object against how it was last sent.
fn due(last: Option<&Sent>, o: &PerceivedObjectReport, now_ms: u64) -> bool {
    let Some(s) = last else { return true };
    let elapsed_ms = now_ms.saturating_sub(s.at_ms);
    let interval_ms = if is_vru(o.class) { VRU_INCLUSION_INTERVAL_MS } else { T_GEN_CPM_MAX_MS };
    if elapsed_ms >= interval_ms || (o.x_m - s.x_m).hypot(o.y_m - s.y_m) > MIN_POSITION_CHANGE_M {
        return true;
    }
    match (o.velocity_mps, s.velocity) {
        (Some((vx, vy)), Some((px, py))) => {
            let speed_change = (vx.hypot(vy) - px.hypot(py)).abs();
            let turn_deg = (vy.atan2(vx) - py.atan2(px)).to_degrees().rem_euclid(360.0);
            let turn_deg = turn_deg.min(360.0 - turn_deg);
            // A direction is only defined while moving; below 0.5 m/s the speed rule decides.
            speed_change > MIN_GROUND_SPEED_CHANGE_MPS
                || (vx.hypot(vy) > MIN_GROUND_SPEED_CHANGE_MPS
                    && px.hypot(py) > MIN_GROUND_SPEED_CHANGE_MPS
                    && turn_deg > MIN_HEADING_CHANGE_DEG)
        }
        // A speed appeared or vanished: the receiver's picture changed.
        (a, b) => a.is_some() != b.is_some(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn car(id: u16, x: f64, v: Option<(f64, f64)>) -> PerceivedObjectReport {
        let mut o = v2x::cpm::sample_cpm(1).objects.remove(0);
        (o.object_id, o.x_m, o.y_m, o.velocity_mps, o.class) = (id, x, 0.0, v, ObjectClassKind::PASSENGER_CAR);
        o
    }

    #[test]
    fn the_etsi_rules_include_new_moved_faster_turned_and_stale_objects() {
        let mut s = InclusionState::default();
        let mut cycle = |t_ms: u64, objects: Vec<PerceivedObjectReport>| {
            let mut o = objects;
            s.apply(ObjectInclusion::Etsi, TimestampIts(t_ms), &mut o);
            o.iter().map(|o| o.object_id).collect::<Vec<_>>()
        };
        // New: both go out.
        assert_eq!(cycle(0, vec![car(1, 50.0, None), car(2, 80.0, Some((-14.0, 0.0)))]), vec![1, 2]);
        // 200 ms later: the parked car has not moved; the moving one moved 2.8 m: neither.
        assert_eq!(cycle(200, vec![car(1, 50.0, None), car(2, 77.2, Some((-14.0, 0.0)))]), Vec::<u16>::new());
        // 400 ms: the moving car is 5.6 m from where it was sent: it goes out.
        assert_eq!(cycle(400, vec![car(1, 50.0, None), car(2, 74.4, Some((-14.0, 0.0)))]), vec![2]);
        // 600 ms: it brakes by 1 m/s within 1.3 m: the speed rule.
        assert_eq!(cycle(600, vec![car(1, 50.0, None), car(2, 73.1, Some((-13.0, 0.0)))]), vec![2]);
        // 800 ms: it turns by 5°.
        let turned = (-13.0 * 5f64.to_radians().cos(), -13.0 * 5f64.to_radians().sin());
        assert_eq!(cycle(800, vec![car(1, 50.0, None), car(2, 72.0, Some(turned))]), vec![2]);
        // 1000 ms: the parked car, 1 s after it was last sent (T_GenCpmMax).
        assert_eq!(cycle(1000, vec![car(1, 50.0, None), car(2, 71.5, Some(turned))]), vec![1]);
        // A pedestrian standing still goes out every 500 ms.
        let mut p = car(3, 20.0, Some((0.0, 0.0)));
        p.class = ObjectClassKind::PEDESTRIAN;
        assert_eq!(cycle(1200, vec![p.clone()]), vec![3]);
        assert_eq!(cycle(1400, vec![p.clone()]), Vec::<u16>::new());
        assert_eq!(cycle(1700, vec![p]), vec![3]);
    }

    #[test]
    fn all_keeps_every_object() {
        let mut s = InclusionState::default();
        for t in [0, 200, 400] {
            let mut o = vec![car(1, 50.0, None), car(2, 80.0, Some((-14.0, 0.0)))];
            assert_eq!(s.apply(ObjectInclusion::All, TimestampIts(t), &mut o), 0);
            assert_eq!(o.len(), 2);
        }
    }
}
