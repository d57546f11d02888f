//! What the robot knows of the main road: the projected states ([`crate::projection`]) of CAMs
//! (V2X) and the pole's CPMs fused into one object per vehicle, kept while hidden (object
//! permanence), and when each will enter and leave the Zone of Danger.
//!
//! Fusion is the seed paper's Algorithm 1: V2X objects are taken first (a connected car knows
//! its own state best); a camera object joins only if its distance in (x, v·scale) to every
//! V2X object is at least ε, otherwise it is taken for the same vehicle and dropped — and only
//! if the two positions' stated 95 % intervals overlap, so that a match the confidences do not
//! support never hides a vehicle.
//!
//! Every state is carried forward from its measurement instant; ZoD timing takes the worst case
//! inside the sender's confidence ([`ThreatModel`]).

use std::collections::HashMap;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

pub use crate::projection::{Freshness, ObjectKey, Projector, Refused, RoadState};
use crate::track::{RoadTrack, TrackParams};
use crate::zone::least_distance_m;
pub use crate::zone::{
    ClassBounds, ThreatClass, ThreatModel, ZodTiming, ZoneOfDanger, KNOWN_SPEED_CONF_MPS, STOPPED_MPS,
};

/// Whether the object moves away from the zone and is beyond it in that direction: the sender
/// stated its direction of travel ([`RoadState::direction_of_travel`]), its whole position
/// interval lies past the zone's edge on that side, and the robot's own speed interval does
/// not say the opposite (where the two disagree, the one that makes it a threat wins). Such an
/// object never enters, however unsure its speed: the seed paper's receding rule, taken from
/// the stated direction instead of a speed bound the CDD often cannot carry.
fn stated_receding(s: &RoadState, zod: &ZoneOfDanger) -> bool {
    let Some(dir) = s.direction_of_travel else { return false };
    let beyond = if dir > 0.0 { s.x_m - s.x_conf_m > zod.end_m } else { s.x_m + s.x_conf_m < zod.start_m };
    let contradicted = s.v_mps.is_some_and(|v| dir * v + s.v_conf_mps < 0.0);
    beyond && !contradicted
}

/// Below this slowest speed a road user's direction of travel says nothing about its lane: a
/// car braking to a stop, or stopped, may be tracked at a small speed either way (campaign
/// seed 1, index 1507: a car stopped in the +x lane inside the zone, tracked at −2.7 m/s with
/// an interval that excluded zero, was ignored by a right turn). The pole states a direction
/// only above a similar speed (its `direction_min_speed_mps`, 3 m/s).
pub const LANE_FROM_DIRECTION_MIN_MPS: f64 = 3.0;

/// The direction of travel in which a road user would be in the zone (+1 along the road
/// line's direction, −1 against it; `None` = it may be either): one whose position interval
/// lies wholly before the zone can only enter it moving +1, one beyond it moving −1; one that
/// overlaps it is in the lane of the direction its sender stated, or of its speed when even
/// the slowest speed of its interval is clearly moving ([`LANE_FROM_DIRECTION_MIN_MPS`]), else
/// either. A manoeuvre that crosses one direction only ([`crate::manoeuvre`]) ignores the
/// other's traffic.
fn conflict_direction(s: &RoadState, zod: &ZoneOfDanger) -> Option<f64> {
    if s.x_m + s.x_conf_m < zod.start_m {
        return Some(1.0);
    }
    if s.x_m - s.x_conf_m > zod.end_m {
        return Some(-1.0);
    }
    if let Some(dir) = s.direction_of_travel {
        // Stated, and the robot's own track agrees that it moves that way clearly.
        let agrees = s.v_mps.is_some_and(|v| dir * v - s.v_conf_mps >= LANE_FROM_DIRECTION_MIN_MPS);
        if agrees {
            return Some(dir);
        }
    }
    let v = s.v_mps?;
    (v.abs() - s.v_conf_mps >= LANE_FROM_DIRECTION_MIN_MPS).then(|| v.signum())
}

/// A fused object with its ZoD timing, as the log line carries it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FusedObject {
    #[serde(flatten)]
    pub key: ObjectKey,
    /// Carried forward to the cycle's time.
    pub x_m: f64,
    /// `None` = unknown.
    pub v_mps: Option<f64>,
    pub t_enter_s: Option<f64>,
    pub t_exit_s: Option<f64>,
    pub inside: bool,
    /// No longer reported (occluded, missed, sender silent) but possibly still on its way to
    /// the zone: kept, with an interval that grows with the worst case, until it is seen
    /// again, has passed the zone, or `fusion.permanence_s` ran out.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub hypothesis: bool,
    /// The direction of travel in which it would be in the zone (None = either): a request
    /// whose manoeuvre crosses only the other direction's traffic ignores it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub conflict_direction: Option<f64>,
}

/// The latest state of every object, keyed by source identity (kept across cycles).
#[derive(Default)]
pub struct World {
    objects: HashMap<ObjectKey, RoadState>,
    /// The robot's own filter of each pole object ([`RoadTrack`]).
    tracks: HashMap<ObjectKey, RoadTrack>,
    /// The measurement instant of the freshest CPM taken (its reference time): perception is as
    /// fresh as this, whatever the network delay.
    pub last_cpm: Option<Instant>,
    pub last_cam: Option<Instant>,
    /// [`World::fuse`]'s working lists, kept across cycles so that a cycle allocates nothing
    /// once they have grown to the road's traffic.
    scratch: FuseScratch,
    /// Per pole: the stretches of the road its sensors state they perceive, from its latest
    /// CPM that carried sensor information, and that CPM's measurement instant.
    coverage: HashMap<u32, (Instant, Vec<[f64; 2]>)>,
}

/// How long a pole's stated perception region holds after the CPM that stated it: the object
/// age limit plus TS 103 324's period of the sensor information container (it is included at
/// least once a second).
pub const COVERAGE_HOLD_EXTRA: Duration = Duration::from_secs(1);

/// What the poles perceive on each approach to the zone, as the robot uses it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ApproachCoverage {
    /// +1: the approach before the zone (traffic along the road line's direction), −1 after.
    pub direction: i8,
    /// The far edge of what is perceived, counted from the zone's edge (m): 0 = nothing.
    pub perceived_m: f64,
}

#[derive(Default)]
struct FuseScratch {
    /// Every object's key, sorted: the connected cars first (`ObjectKey`'s order), then the
    /// camera objects.
    keys: Vec<ObjectKey>,
    /// (gate distance, camera index, car index) of every pair inside Algorithm 1's gate.
    pairs: Vec<(f64, usize, usize)>,
    /// Per camera object: taken for a connected car's copy.
    copy: Vec<bool>,
    /// (car index, pole) that already has its copy.
    cars_taken: Vec<(usize, u32)>,
}

/// How [`World::fuse`] gates and times.
#[derive(Debug, Clone, Copy)]
pub struct FusionParams {
    pub max_age: Duration,
    /// How long an object no longer reported is kept as a hypothesis (object permanence).
    pub permanence: Duration,
    /// Treat each approach as open at the far edge of what the poles state they perceive
    /// (a road user may be just beyond it at the envelope's speed). Off only for the seed
    /// paper's replication, whose robot did not.
    pub open_ends: bool,
    pub epsilon: f64,
    pub speed_scale_s: f64,
    pub threat: ThreatModel,
    pub track: TrackParams,
}

impl World {
    pub fn update(&mut self, s: RoadState) {
        // A late copy never replaces a newer state.
        match self.objects.get(&s.key) {
            Some(old) if old.measured > s.measured => {}
            _ => {
                self.objects.insert(s.key, s);
            }
        }
    }

    /// A CPM's objects update the pole's picture, each through the robot's own track of it
    /// ([`RoadTrack`]): the state kept is the filter's, so that the speed and its bound come
    /// from the successive positions when the CPM cannot bound them. A CPM need not list every
    /// object the pole tracks (TS 103 324 object inclusion rules; a camera may miss a frame),
    /// so an object missing from one CPM is not taken as gone: it stays, carried forward, and
    /// becomes a hypothesis when it ages out.
    ///
    /// An object with a new id always starts a track of its own, and the track of an id that
    /// vanished is never handed to it: from the robot's side a switched id (the pole's tracker
    /// lost and re-found a road user) and a new road user while another is missed for a frame
    /// look the same. Handing the track over merged two cars in the campaign (seed 1, index
    /// 9662: a car at 29 m/s took over the 11 m/s track of a missed one and was timed at
    /// 8 m/s, an unsafe PASS); keeping both costs availability only (0.464 → 0.448 over
    /// 10,000 scenarios) while the old one runs out as a hypothesis.
    /// `measured` is the CPM's reference time on the local clock.
    pub fn update_from_cpm(&mut self, states: &[RoadState], measured: Instant, p: &FusionParams) {
        for s in states {
            self.track_cpm_object(s, p);
        }
        if self.last_cpm.is_none_or(|t| measured > t) {
            self.last_cpm = Some(measured);
        }
    }

    fn track_cpm_object(&mut self, s: &RoadState, p: &FusionParams) {
        let stated_v = s.v_mps.map(|v| (v, s.v_conf_mps));
        let track = match self.tracks.get_mut(&s.key) {
            // A late or repeated copy (the same CPM by OBU and broker) is no new measurement.
            Some(t) if t.measured >= s.measured => return,
            Some(t) => {
                t.predict_to(s.measured, &p.track);
                t.update_position(s.x_m, s.x_conf_m);
                t
            }
            None => {
                self.tracks.entry(s.key).or_insert(RoadTrack::new(s.x_m, s.x_conf_m, stated_v, s.measured, &p.track))
            }
        };
        if let Some((v, conf)) = stated_v.filter(|_| track.updates > 1) {
            track.update_speed(v, conf);
        }
        let speed = track.speed();
        let filtered = RoadState {
            x_m: track.x_m(),
            x_conf_m: track.x_conf_m(),
            v_mps: speed.map(|s| s.0),
            v_conf_mps: speed.map_or(f64::INFINITY, |s| s.1),
            accel: track.accel(),
            ..s.clone()
        };
        self.objects.insert(s.key, filtered);
    }

    /// A pole's CPM stated these perceived stretches (an empty list: it stated none, and its
    /// last statement holds until it ages out).
    pub fn update_coverage(&mut self, pole: u32, measured: Instant, stretches: &[[f64; 2]]) {
        if stretches.is_empty() {
            return;
        }
        let e = self.coverage.entry(pole).or_insert_with(|| (measured, Vec::new()));
        if measured >= e.0 || e.1.is_empty() {
            e.0 = measured;
            e.1.clear();
            e.1.extend_from_slice(stretches);
        }
    }

    /// How far the fresh perception regions reach on each approach, from the zone's edges:
    /// the farthest perceived point on that side (the stretches between it and the zone are
    /// fed only through what is perceived: the robot's tracks and hypotheses cover them).
    pub fn approach_coverage(&self, now: Instant, p: &FusionParams, zod: &ZoneOfDanger) -> [ApproachCoverage; 2] {
        let hold = p.max_age + COVERAGE_HOLD_EXTRA;
        let (mut before, mut after) = (zod.start_m, zod.end_m);
        for (measured, stretches) in self.coverage.values() {
            if now.saturating_duration_since(*measured) > hold {
                continue;
            }
            for iv in stretches {
                if iv[0] < zod.start_m {
                    before = before.min(iv[0]);
                }
                if iv[1] > zod.end_m {
                    after = after.max(iv[1]);
                }
            }
        }
        [
            ApproachCoverage { direction: 1, perceived_m: zod.start_m - before },
            ApproachCoverage { direction: -1, perceived_m: after - zod.end_m },
        ]
    }

    /// Every object measured within `max_age` whose speed is known to within
    /// [`KNOWN_SPEED_CONF_MPS`] and is moving: (its direction, its speed). What the site's
    /// speed cap is learned from.
    pub fn measured_speeds(&self, now: Instant, max_age: Duration, mut f: impl FnMut(f64, f64)) {
        for s in self.objects.values() {
            if now.saturating_duration_since(s.measured) > max_age || s.v_conf_mps > KNOWN_SPEED_CONF_MPS {
                continue;
            }
            if let Some(v) = s.v_mps.filter(|v| v.abs() > STOPPED_MPS) {
                f(v.signum(), v.abs());
            }
        }
    }

    pub fn len(&self) -> usize {
        self.objects.len()
    }

    pub fn is_empty(&self) -> bool {
        self.objects.is_empty()
    }

    /// Whether an object no longer reported for `age` is kept as a hypothesis: it may still
    /// reach the zone — it is on this road and was not receding from the zone (by its speed, or
    /// by the direction its sender stated). It is gone once the trailing end of its interval
    /// (the far end of its position interval, at the slowest speed inside its confidence) has
    /// passed the zone's far edge even braking as hard as any road user can
    /// (`threat.max_decel_mps2`). Until then it is kept `permanence` at least — a car hidden
    /// behind a truck may be the one that brakes to a stop in the zone (campaign seed 1, index
    /// 8609 once the id-switch model changed its noise) — and beyond that as long as, at its
    /// slowest speed without braking, it may still be on its way through a gap between
    /// sensors, however long that takes. A stopped one is kept only while its interval overlaps
    /// the zone (stopped outside, it is no threat under the ZoD rule until seen moving), and
    /// one of unknown speed `permanence`. Leaving a sensor's view is no evidence of anything: a
    /// road user hidden behind a truck or in a gap between sensors is still there.
    fn hypothesis_alive(
        s: &RoadState,
        age: Duration,
        permanence: Duration,
        zod: &ZoneOfDanger,
        threat: &ThreatModel,
    ) -> bool {
        let dt_s = age.as_secs_f64();
        if !zod.covers_lateral(s.lateral_m) || stated_receding(s, zod) {
            return false;
        }
        let Some(v) = s.v_mps else { return age <= permanence };
        if v.abs() <= STOPPED_MPS {
            let overlaps = s.x_m + s.x_conf_m >= zod.start_m && s.x_m - s.x_conf_m <= zod.end_m;
            return overlaps && age <= permanence;
        }
        let (dir, slowest) = (v.signum(), (v.abs() - s.v_conf_mps).max(0.0));
        let receding = (dir > 0.0 && s.x_m - s.x_conf_m > zod.end_m) || (dir < 0.0 && s.x_m + s.x_conf_m < zod.start_m);
        if receding {
            return false;
        }
        let not_past = |trailing: f64| if dir > 0.0 { trailing <= zod.end_m } else { trailing >= zod.start_m };
        // Past the zone even braking at the hardest from its slowest speed: gone.
        if !not_past(s.x_m - dir * s.x_conf_m + dir * least_distance_m(slowest, dt_s, threat.max_decel_mps2)) {
            return false;
        }
        // It may have braked to a stop inside the zone: kept `permanence` at least.
        if age <= permanence {
            return true;
        }
        // After that, only while it may still be on its way at its slowest speed.
        slowest > STOPPED_MPS && not_past(s.x_m - dir * s.x_conf_m + dir * slowest * dt_s)
    }

    /// Whether the vanished pole object `k` is explained by a newer track of the same pole (its
    /// tracker lost it and found it again under a new id): the newer one was born after `k`'s
    /// last measurement and lies, in position and speed, inside `k`'s predicted 95 % gates
    /// ([`RoadTrack::explained_by`]). A new id is never handed the old track (a missed frame
    /// looks the same as a switch at first); the old one gives way only once the new one has
    /// proven to be it.
    fn explained(tracks: &HashMap<ObjectKey, RoadTrack>, k: &ObjectKey, p: &TrackParams) -> bool {
        let (ObjectKey::Camera { pole, .. }, Some(old)) = (k, tracks.get(k)) else { return false };
        tracks.iter().any(|(other, t)| {
            other != k && matches!(other, ObjectKey::Camera { pole: q, .. } if q == pole) && old.explained_by(t, p)
        })
    }

    /// Algorithm 1: V2X first, camera objects only if ≥ ε from every V2X object in
    /// (x at the camera's measurement instant, v·speed_scale) or outside its stated interval;
    /// one of unknown speed always. Objects measured longer than `max_age` ago are kept only
    /// as hypotheses while they may still reach the zone (at most `permanence`); the others
    /// are carried forward from their measurement instant to `now` at their speed, then timed
    /// in the worst case inside their confidence.
    pub fn fuse(&mut self, now: Instant, p: &FusionParams, zod: &ZoneOfDanger, out: &mut Vec<FusedObject>) {
        out.clear();
        let tracks = &self.tracks;
        self.objects.retain(|k, s| {
            let age = now.saturating_duration_since(s.measured);
            age <= p.max_age
                || (Self::hypothesis_alive(s, age, p.permanence, zod, &p.threat)
                    && !Self::explained(tracks, k, &p.track))
        });
        let objects = &self.objects;
        self.tracks.retain(|k, _| objects.contains_key(k));
        let sc = &mut self.scratch;
        sc.keys.clear();
        sc.keys.extend(self.objects.keys().copied());
        sc.keys.sort();
        let n_v2x = sc.keys.iter().take_while(|k| matches!(k, ObjectKey::V2x { .. })).count();
        let (v2x, cameras) = sc.keys.split_at(n_v2x);
        let objects = &self.objects;
        let push = |s: &RoadState, out: &mut Vec<FusedObject>| {
            // Dead reckoning from the measurement: a CAM at 2 Hz is up to 0.5 s old, a CPM
            // object up to its latency plus its age at the pole.
            let age = now.saturating_duration_since(s.measured);
            let dt = age.as_secs_f64();
            let x = s.x_m + s.v_mps.unwrap_or(0.0) * dt;
            let on_this_road = zod.covers_lateral(s.lateral_m);
            // The worst case runs from the measurement, not from the nominal position now: an
            // object of unknown speed, or one that may accelerate, may have come closer since.
            let t = if on_this_road && stated_receding(s, zod) {
                // Beyond the zone and moving away from it, as its sender stated.
                ZodTiming { t_enter_s: None, t_exit_s: None }
            } else if on_this_road && zod.surely_left(s.x_m, s.x_conf_m, s.v_mps, s.v_conf_mps, dt, &p.threat) {
                // It overlapped the zone when measured and has left it since, even braking
                // at the hardest: receding now (the seed paper's rule), not inside.
                ZodTiming { t_enter_s: None, t_exit_s: None }
            } else if on_this_road {
                let w = zod.worst_case_timing(s.x_m, s.x_conf_m, s.v_mps, s.v_conf_mps, s.accel, s.class, &p.threat);
                ZodTiming {
                    t_enter_s: w.t_enter_s.map(|t| (t - dt).max(0.0)),
                    t_exit_s: zod.timing(x, s.v_mps.unwrap_or(0.0)).t_exit_s.filter(|_| s.v_mps.is_some()),
                }
            } else {
                ZodTiming { t_enter_s: None, t_exit_s: None }
            };
            out.push(FusedObject {
                key: s.key,
                x_m: x,
                v_mps: s.v_mps,
                t_enter_s: t.t_enter_s,
                t_exit_s: t.t_exit_s,
                inside: on_this_road && zod.contains(x),
                hypothesis: age > p.max_age,
                conflict_direction: conflict_direction(s, zod),
            });
        };
        for k in v2x {
            push(&objects[k], out);
        }
        // Algorithm 1's gate, then one camera copy per connected car and pole: the pairs
        // inside the gate are taken nearest first, each car and each camera object at most
        // once. A connected car is one vehicle: a second camera object in its gate is another
        // road user beside it (campaign seed 1, index 7671: a truck at 16 m/s, tracked at
        // 12.6 m/s by the robot, 2 m from a connected 9.5 m/s car whose own camera copy was
        // there too, was dropped as a second copy while it approached the zone).
        sc.pairs.clear();
        for (ci, k) in cameras.iter().enumerate() {
            for (vi, o) in v2x.iter().enumerate() {
                if let Some(d) = copy_distance(&objects[k], &objects[o], p) {
                    sc.pairs.push((d, ci, vi));
                }
            }
        }
        sc.pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        sc.copy.clear();
        sc.copy.resize(cameras.len(), false);
        sc.cars_taken.clear();
        for &(_, ci, vi) in &sc.pairs {
            let ObjectKey::Camera { pole, .. } = cameras[ci] else { continue };
            if sc.copy[ci] || sc.cars_taken.contains(&(vi, pole)) {
                continue;
            }
            sc.copy[ci] = true;
            sc.cars_taken.push((vi, pole));
        }
        for (ci, k) in cameras.iter().enumerate() {
            if !sc.copy[ci] {
                push(&objects[k], out);
            }
        }
        if p.open_ends {
            // Each approach is open at the far edge of what is perceived: a road user may be
            // just beyond it, at the fastest the envelope allows (the cap: it cannot be
            // faster, and is not assumed slower).
            for a in self.approach_coverage(now, p, zod) {
                let dir = f64::from(a.direction);
                let lane = p.threat.for_direction(dir);
                let cap = if lane.max_speed_mps.is_finite() { lane.max_speed_mps } else { lane.unknown_speed_mps };
                let x = if dir > 0.0 { zod.start_m - a.perceived_m } else { zod.end_m + a.perceived_m };
                out.push(FusedObject {
                    key: ObjectKey::OpenEnd { direction: a.direction },
                    x_m: x,
                    v_mps: Some(dir * cap),
                    t_enter_s: Some(if cap > 0.0 { a.perceived_m / cap } else { f64::INFINITY }),
                    t_exit_s: None,
                    inside: false,
                    hypothesis: true,
                    conflict_direction: Some(dir),
                });
            }
        }
    }
}

/// Algorithm 1's gate: the distance in (x, v · speed scale) between camera object `c` and
/// connected car `o`, when `c` may be a copy of `o` (`None` otherwise).
fn copy_distance(c: &RoadState, o: &RoadState, p: &FusionParams) -> Option<f64> {
    // Compared where the V2X object was when the camera measured (its own speed is
    // known to a few cm/s), not by carrying both to `now`: a camera object whose
    // speed is not known yet cannot be carried, and held still at its old place it
    // met a connected car that had since driven up to it (campaign seed 1, stress
    // index 1268: a 29 m/s car was taken for the connected 20 m/s one behind it).
    let since_v2x_s = if c.measured >= o.measured {
        c.measured.duration_since(o.measured).as_secs_f64()
    } else {
        -o.measured.duration_since(c.measured).as_secs_f64()
    };
    let dx = c.x_m - (o.x_m + o.v_mps.unwrap_or(0.0) * since_v2x_s);
    // A camera object whose speed is not known to within the gate (ε over the
    // speed scale) is never taken for a connected car: a position alone cannot tell
    // two cars side by side, and a speed as unsure as the gate is wide cannot
    // either (campaign seed 1, index 9279: a 28 m/s car overtaking a connected
    // 21 m/s one was dropped as its copy, first before its speed was known, then on
    // a two-report estimate).
    let dv = match (c.v_mps, o.v_mps) {
        // (An unbounded or NaN confidence fails the comparison as well.)
        (Some(_), _) if c.v_conf_mps.is_nan() || c.v_conf_mps * p.speed_scale_s > p.epsilon => return None,
        (Some(a), Some(b)) => (a - b) * p.speed_scale_s,
        (None, _) => return None,
        _ => 0.0,
    };
    let stated = c.x_conf_m + o.x_conf_m;
    let d = (dx * dx + dv * dv).sqrt();
    (d < p.epsilon && (stated <= 0.0 || dx.abs() <= stated)).then_some(d)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geo::{LocalFrame, RoadLine};
    use crate::projection::{direction_along, stated_or_unbounded};
    use std::time::SystemTime;
    use v2x::cam::Cam;
    use v2x::cpm::Cpm;
    use v2x::GeoPosition;
    use v2x::TimestampIts;

    fn state(key: ObjectKey, x: f64, v: f64) -> RoadState {
        RoadState {
            key,
            x_m: x,
            v_mps: Some(v),
            lateral_m: 0.0,
            x_conf_m: 0.0,
            v_conf_mps: 0.0,
            direction_of_travel: None,
            class: ThreatClass::Car,
            accel: None,
            measured: Instant::now(),
            measured_unix_ms: 0,
        }
    }

    fn params(max_age_s: u64) -> FusionParams {
        FusionParams {
            open_ends: false,
            max_age: Duration::from_secs(max_age_s),
            permanence: Duration::from_secs(max_age_s),
            epsilon: 5.0,
            speed_scale_s: 1.0,
            threat: ThreatModel::CONSTANT_VELOCITY,
            track: TrackParams { jerk_sd_mps3: 1.0, initial_accel_sd_mps2: 1.5, initial_speed_sd_mps: 25.0 },
        }
    }

    #[test]
    fn zod_timing_cases() {
        let z = ZoneOfDanger::around(0.0, 50.0);
        // Approaching from below at 10 m/s, 75 m before the zone centre.
        let t = z.timing(-75.0, 10.0);
        assert_eq!((t.t_enter_s, t.t_exit_s), (Some(5.0), Some(10.0)));
        // Approaching from above.
        let t = z.timing(60.0, -7.0);
        assert_eq!((t.t_enter_s, t.t_exit_s), (Some(5.0), Some(85.0 / 7.0)));
        // Receding below / above, stopped outside: never.
        assert_eq!(z.timing(-30.0, -5.0).t_enter_s, None);
        assert_eq!(z.timing(40.0, 5.0).t_enter_s, None);
        assert_eq!(z.timing(-40.0, 0.0), ZodTiming { t_enter_s: None, t_exit_s: None });
        // Inside: enter 0, exit by direction; stopped inside never exits.
        assert_eq!(z.timing(5.0, 10.0), ZodTiming { t_enter_s: Some(0.0), t_exit_s: Some(2.0) });
        assert_eq!(z.timing(5.0, -10.0), ZodTiming { t_enter_s: Some(0.0), t_exit_s: Some(3.0) });
        assert_eq!(z.timing(5.0, 0.0), ZodTiming { t_enter_s: Some(0.0), t_exit_s: None });
    }

    #[test]
    fn worst_case_timing_inside_the_confidence() {
        const V: ThreatClass = ThreatClass::Car;
        let z = ZoneOfDanger::around(0.0, 50.0);
        let cv = ThreatModel::CONSTANT_VELOCITY;
        // No confidence, no acceleration: the constant-velocity answer.
        assert_eq!(z.worst_case_timing(-75.0, 0.0, Some(10.0), 0.0, None, V, &cv).t_enter_s, Some(5.0));
        // 5 m nearer and 2 m/s faster: 45 m at 12 m/s.
        assert!(
            (z.worst_case_timing(-75.0, 5.0, Some(10.0), 2.0, None, V, &cv).t_enter_s.unwrap() - 45.0 / 12.0).abs()
                < 1e-9
        );
        // With 2 m/s² on top: 50 = 10 t + t² → t = 3.66 s.
        let accel = ThreatModel { unknown_speed_mps: 30.0, max_decel_mps2: 9.0, ..ThreatModel::CONSTANT_VELOCITY }
            .with(V, ClassBounds::accel(2.0));
        let t = z.worst_case_timing(-75.0, 0.0, Some(10.0), 0.0, None, V, &accel).t_enter_s.unwrap();
        assert!((10.0 * t + t * t - 50.0).abs() < 1e-9, "{t}");
        // A cyclist at the same place and speed cannot add a car's acceleration.
        assert_eq!(
            z.worst_case_timing(-75.0, 0.0, Some(10.0), 0.0, None, ThreatClass::Bicycle, &accel).t_enter_s,
            Some(5.0)
        );
        // Unknown speed: within reach from either side at the assumed 30 m/s.
        assert_eq!(z.worst_case_timing(85.0, 0.0, None, 0.0, None, V, &accel).t_enter_s, Some(2.0));
        assert_eq!(z.worst_case_timing(-85.0, 0.0, None, 0.0, None, V, &accel).t_enter_s, Some(2.0));
        assert_eq!(z.worst_case_timing(-85.0, 0.0, None, 0.0, None, V, &cv).t_enter_s, None);
        // An interval that reaches into the zone counts as inside.
        assert_eq!(z.worst_case_timing(-27.0, 3.0, Some(-5.0), 0.0, None, V, &cv).t_enter_s, Some(0.0));
        // Receding stays out.
        assert_eq!(z.worst_case_timing(-40.0, 1.0, Some(-5.0), 1.0, None, V, &accel).t_enter_s, None);
        // Physical: capped at 12 m/s, 2 m/s² gets 10 → 12 m/s in 1 s (11 m), then 39 m at 12 m/s.
        let capped = ThreatModel { max_speed_mps: 12.0, ..accel };
        let t = z.worst_case_timing(-75.0, 0.0, Some(10.0), 0.0, None, V, &capped).t_enter_s.unwrap();
        assert!((t - (1.0 + 39.0 / 12.0)).abs() < 1e-9, "{t}");
        // An unbounded speed confidence is the cap, not infinity; a measured speeder keeps its speed.
        assert!(
            (z.worst_case_timing(-75.0, 0.0, Some(10.0), f64::INFINITY, None, V, &capped).t_enter_s.unwrap()
                - 50.0 / 12.0)
                .abs()
                < 1e-9
        );
        assert!(
            (z.worst_case_timing(-75.0, 0.0, Some(20.0), 1.0, None, V, &capped).t_enter_s.unwrap() - 50.0 / 20.0).abs()
                < 1e-9
        );
    }

    #[test]
    fn unavailable_and_out_of_range_confidences_are_unbounded() {
        assert_eq!(stated_or_unbounded(f64::NAN), f64::INFINITY);
        assert_eq!(stated_or_unbounded(f64::INFINITY), f64::INFINITY);
        assert_eq!(stated_or_unbounded(0.8), 0.8);
    }

    #[test]
    fn fusion_prefers_v2x_and_gates_by_epsilon() {
        let z = ZoneOfDanger::around(0.0, 50.0);
        let mut w = World::default();
        w.update(state(ObjectKey::V2x { station_id: 7 }, -60.0, 9.0));
        // Same car seen by the camera, 2 m and 0.5 m/s off: not added.
        w.update(state(ObjectKey::Camera { pole: 1, object_id: 3 }, -58.0, 8.5));
        // Another car 30 m away: added.
        w.update(state(ObjectKey::Camera { pole: 1, object_id: 4 }, -90.0, 9.0));
        // Same place but opposite speed (scale 1 s: 18 m/s apart in v): added.
        w.update(state(ObjectKey::Camera { pole: 1, object_id: 5 }, -60.0, -9.0));
        let mut out = Vec::new();
        w.fuse(Instant::now(), &params(2), &z, &mut out);
        let keys: Vec<ObjectKey> = out.iter().map(|o| o.key).collect();
        // (Created just before `fuse`: dead reckoning moved them by microseconds only.)
        assert_eq!(
            keys,
            vec![
                ObjectKey::V2x { station_id: 7 },
                ObjectKey::Camera { pole: 1, object_id: 4 },
                ObjectKey::Camera { pole: 1, object_id: 5 }
            ]
        );
        assert!((out[0].t_enter_s.unwrap() - 35.0_f64 / 9.0).abs() < 1e-3);
        // With stated confidences that do not reach each other (0.5 + 0.5 m < 2 m), the camera
        // object is not taken for the V2X car: it stays in.
        let mut w = World::default();
        w.update(RoadState { x_conf_m: 0.5, ..state(ObjectKey::V2x { station_id: 7 }, -60.0, 9.0) });
        w.update(RoadState { x_conf_m: 0.5, ..state(ObjectKey::Camera { pole: 1, object_id: 3 }, -58.0, 8.5) });
        w.fuse(Instant::now(), &params(2), &z, &mut out);
        assert_eq!(out.len(), 2);
    }

    #[test]
    fn stale_objects_are_forgotten_and_states_carried_from_their_measurement() {
        let z = ZoneOfDanger::around(0.0, 50.0);
        let mut w = World::default();
        let mut old = state(ObjectKey::V2x { station_id: 1 }, 0.0, 0.0);
        old.measured = Instant::now() - Duration::from_secs(5);
        w.update(old);
        let mut out = Vec::new();
        w.fuse(Instant::now(), &params(2), &z, &mut out);
        assert!(out.is_empty() && w.is_empty());
        // Measured 0.5 s ago at 10 m/s: 5 m further on now.
        let now = Instant::now();
        w.update(RoadState {
            measured: now - Duration::from_millis(500),
            ..state(ObjectKey::V2x { station_id: 2 }, -100.0, 10.0)
        });
        // A late copy of an older measurement does not replace it.
        w.update(RoadState {
            measured: now - Duration::from_millis(900),
            ..state(ObjectKey::V2x { station_id: 2 }, -200.0, 10.0)
        });
        w.fuse(now, &params(2), &z, &mut out);
        assert!((out[0].x_m + 95.0).abs() < 1e-9, "{}", out[0].x_m);
    }

    #[test]
    fn freshness_rejects_future_and_old_measurements() {
        let f = Freshness { max_age: Duration::from_millis(1500), max_future: Duration::from_millis(250) };
        let (now, now_sys) = (Instant::now(), SystemTime::now());
        assert_eq!(
            f.measured_at(now_sys - Duration::from_millis(400), now, now_sys),
            Ok(now - Duration::from_millis(400))
        );
        assert_eq!(
            f.measured_at(now_sys + Duration::from_millis(100), now, now_sys),
            Ok(now + Duration::from_millis(100))
        );
        assert_eq!(f.measured_at(now_sys + Duration::from_millis(400), now, now_sys), Err(Refused::Future));
        assert_eq!(f.measured_at(now_sys - Duration::from_secs(2), now, now_sys), Err(Refused::TooOld));
    }

    #[test]
    fn projections_of_cam_and_cpm() {
        let frame = LocalFrame::new(52.0, 10.0);
        let road = RoadLine::new(vec![(-200.0, 0.0), (200.0, 0.0)]).unwrap(); // west → east
        let p = Projector { frame, road };
        let fresh = Freshness { max_age: Duration::from_millis(1500), max_future: Duration::from_millis(250) };
        let (now, now_sys) = (Instant::now(), v2x::units::from_unix_ms(1_797_210_000_000));
        let gdt_300ms_ago =
            TimestampIts::from_system_time(now_sys - Duration::from_millis(300)).generation_delta_time();
        let (lat, lon) = frame.to_wgs84(-50.0, 3.0);
        let cam = Cam {
            station_id: 9,
            station_type: 5,
            generation_delta_time: gdt_300ms_ago,
            position: GeoPosition::new(lat, lon),
            heading_deg: Some(90.0),
            heading_confidence_deg: Some(1.0),
            speed_mps: Some(10.0),
            speed_confidence_mps: Some(0.3),
            length_m: None,
            width_m: None,
            path_history: None,
        };
        let s = p.cam(&cam, now, now_sys, &fresh).unwrap().unwrap();
        assert!(
            (s.x_m - 150.0).abs() < 1e-6 && (s.v_mps.unwrap() - 10.0).abs() < 1e-9 && (s.lateral_m - 3.0).abs() < 1e-6
        );
        assert_eq!((s.measured, s.v_conf_mps), (now - Duration::from_millis(300), 0.3));
        let west = Cam { heading_deg: Some(270.0), ..cam.clone() };
        assert!((p.cam(&west, now, now_sys, &fresh).unwrap().unwrap().v_mps.unwrap() + 10.0).abs() < 1e-9);
        // No speed: unknown, not zero.
        let still = Cam { speed_mps: None, ..cam.clone() };
        assert_eq!(p.cam(&still, now, now_sys, &fresh).unwrap().unwrap().v_mps, None);
        // A CPM from a pole 10 m east of the origin: object 30 m further east, moving west.
        let (plat, plon) = frame.to_wgs84(10.0, 0.0);
        let report = v2x::cpm::PerceivedObjectReport {
            object_id: 4,
            measurement_delta_ms: -40,
            x_m: 30.0,
            y_m: 0.0,
            position_confidence_m: 1.0,
            velocity_mps: Some((-12.0, 0.0)),
            velocity_confidence_mps: 1.0,
            velocity_direction_confidence_deg: f64::NAN,
            age_ms: 0,
            class: v2x::cpm::ObjectClassKind::PASSENGER_CAR,
            class_confidence_pct: 90,
            sensor_ids: vec![1],
            dimensions: None,
            heading_deg: None,
        };
        let cpm = Cpm {
            station_id: 1001,
            reference_time: v2x::TimestampIts::from_unix_ms(1_797_209_999_900),
            reference_position: GeoPosition::new(plat, plon),
            sensors: vec![],
            objects: vec![
                report.clone(),
                v2x::cpm::PerceivedObjectReport {
                    object_id: 5,
                    velocity_mps: None,
                    measurement_delta_ms: 0,
                    ..report.clone()
                },
            ],
            total_objects: 2,
            segment: None,
            originating_rsu: false,
        };
        let mut out = Vec::new();
        assert_eq!(p.cpm(&cpm, now, now_sys, &fresh, &mut out), (0, 0));
        assert!((out[0].x_m - 240.0).abs() < 1e-6 && (out[0].v_mps.unwrap() + 12.0).abs() < 1e-9);
        assert_eq!(out[0].measured_unix_ms, 1_797_209_999_860);
        assert_eq!(out[0].measured, now - Duration::from_millis(140));
        assert_eq!(out[1].v_mps, None, "a CPM object without velocity has an unknown speed");
        // Too old: refused and counted.
        let old = Cpm { reference_time: v2x::TimestampIts::from_unix_ms(1_797_209_990_000), ..cpm };
        out.clear();
        assert_eq!(p.cpm(&old, now, now_sys, &fresh, &mut out), (2, 0));
        assert!(out.is_empty());
    }

    #[test]
    fn a_new_id_while_another_is_missed_starts_its_own_track() {
        // Campaign seed 1, index 9662 in small: a slow car (object 2, 11 m/s) is tracked; one
        // CPM misses it and lists a new fast car (object 1, 29 m/s) nearby. The fast car's
        // track must not inherit the slow one's speed, and the slow one must not be lost.
        let p = FusionParams { max_age: Duration::from_millis(1500), permanence: Duration::from_secs(6), ..params(1) };
        let t0 = Instant::now();
        let obj = |id: u16, x: f64, v: Option<f64>, at: Instant| RoadState {
            key: ObjectKey::Camera { pole: 7, object_id: id },
            x_m: x,
            v_mps: v,
            lateral_m: 0.0,
            x_conf_m: 8.0,
            v_conf_mps: f64::INFINITY,
            direction_of_travel: None,
            class: ThreatClass::Car,
            accel: None,
            measured: at,
            measured_unix_ms: 0,
        };
        let mut w = World::default();
        for k in 0..10 {
            let at = t0 + Duration::from_millis(200 * k);
            w.update_from_cpm(&[obj(2, 200.0 - 11.0 * 0.2 * k as f64, Some(-11.0), at)], at, &p);
        }
        let at = t0 + Duration::from_millis(2000);
        w.update_from_cpm(&[obj(1, 180.0, None, at)], at, &p);
        for k in 1..=3 {
            let at = t0 + Duration::from_millis(2000 + 200 * k);
            let x1 = 180.0 - 29.0 * 0.2 * k as f64;
            w.update_from_cpm(
                &[obj(1, x1, Some(-29.0), at), obj(2, 178.0 - 11.0 * 0.2 * k as f64, Some(-11.0), at)],
                at,
                &p,
            );
        }
        let fast = &w.objects[&ObjectKey::Camera { pole: 7, object_id: 1 }];
        let (v, conf) = (fast.v_mps.expect("speed from its positions"), fast.v_conf_mps);
        assert!((v + 29.0).abs() <= conf, "the fast car's interval {v} ± {conf} holds its 29 m/s");
        let slow = &w.objects[&ObjectKey::Camera { pole: 7, object_id: 2 }];
        assert!((slow.v_mps.unwrap() + 11.0).abs() <= slow.v_conf_mps, "the slow car keeps its own track");
    }

    #[test]
    fn a_stated_direction_bounds_which_way_an_object_of_unknown_speed_goes() {
        // A cone of ±5° around a direction 10° off the line: along it; 85° off: across, unknown;
        // the opposite way: against it. Unavailable or out of range: nothing.
        let line = (1.0, 0.0);
        let at = |deg: f64| (deg.to_radians().cos() * 12.0, deg.to_radians().sin() * 12.0);
        assert_eq!(direction_along(at(10.0), 5.0, line), Some(1.0));
        assert_eq!(direction_along(at(85.0), 5.0, line), None);
        assert_eq!(direction_along(at(190.0), 5.0, line), Some(-1.0));
        assert_eq!(direction_along(at(10.0), f64::NAN, line), None);
        assert_eq!(direction_along(at(10.0), f64::INFINITY, line), None);
        assert_eq!(direction_along((0.0, 0.0), 5.0, line), None);
    }

    #[test]
    fn a_new_track_stated_to_drive_away_is_no_threat_and_leaves_no_hypothesis() {
        // The chain's case: a car appears at the near edge of a camera that looks away from the
        // zone (zone −25..25, the car at 60 m), its first CPM reports already with the pole's
        // direction of travel but a speed the CDD cannot bound. Stated receding: never enters;
        // once it is no longer reported it is not kept as a hypothesis. Without the direction
        // the same report is a threat at the unknown-speed worst case, and stays one.
        let p = FusionParams {
            max_age: Duration::from_millis(500),
            permanence: Duration::from_secs(6),
            threat: ThreatModel { unknown_speed_mps: 30.0, max_speed_mps: 30.0, ..ThreatModel::CONSTANT_VELOCITY }
                .with(ThreatClass::Car, ClassBounds::accel(3.0)),
            ..params(1)
        };
        let zod = ZoneOfDanger::around(0.0, 50.0);
        let t0 = Instant::now();
        let report = |direction: Option<f64>| RoadState {
            x_conf_m: 2.0,
            v_mps: Some(14.0),
            v_conf_mps: f64::INFINITY,
            direction_of_travel: direction,
            measured: t0,
            ..state(ObjectKey::Camera { pole: 1, object_id: 9 }, 60.0, 14.0)
        };
        let mut out = Vec::new();
        for (direction, threat) in [(Some(1.0), false), (None, true)] {
            let mut w = World::default();
            w.update_from_cpm(&[report(direction)], t0, &p);
            w.fuse(t0 + Duration::from_millis(100), &p, &zod, &mut out);
            assert_eq!(out[0].t_enter_s.is_some(), threat, "{direction:?}: {:?}", out[0]);
            // Not reported for 2 s: a hypothesis only without the direction.
            w.fuse(t0 + Duration::from_secs(2), &p, &zod, &mut out);
            assert_eq!(out.len(), usize::from(threat), "{direction:?}");
        }
        // The robot's own track says it approaches (positions 3 s long; a zone farther on so
        // that it is still outside): that wins.
        let zod = ZoneOfDanger::around(-100.0, 50.0);
        let mut w = World::default();
        for k in 0..15 {
            let at = t0 + Duration::from_millis(200 * k);
            w.update_from_cpm(
                &[RoadState { x_m: 60.0 - 14.0 * 0.2 * k as f64, measured: at, ..report(Some(1.0)) }],
                at,
                &p,
            );
        }
        w.fuse(t0 + Duration::from_millis(2900), &p, &zod, &mut out);
        assert!(!out[0].inside && out[0].t_enter_s.is_some_and(|t| t < 5.0), "{:?}", out[0]);
    }
}
