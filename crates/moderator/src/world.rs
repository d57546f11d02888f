//! What the robot knows of the main road: every vehicle projected onto the reference line as
//! (x, v) — along-road position and signed speed — fused from CAMs (V2X) and the pole's CPMs,
//! and when each will enter and leave the Zone of Danger.
//!
//! Fusion is the seed paper's Algorithm 1: V2X objects are taken first (a connected car knows
//! its own state best); a camera object joins only if its distance in (x, v·scale) to every
//! V2X object is at least ε, otherwise it is taken for the same vehicle and dropped.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use serde::{Deserialize, Deserializer, Serialize};
use v2x::cam::Cam;
use v2x::cpm::Cpm;

use crate::geo::{LocalFrame, RoadLine};

/// Where an object's state came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "snake_case", tag = "source")]
pub enum ObjectKey {
    /// A connected vehicle, by its CAM station id.
    V2x { station_id: u32 },
    /// A pole camera track, by the pole's station id and the CPM objectId.
    Camera { pole: u32, object_id: u16 },
}

/// One object on the road line.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RoadState {
    pub key: ObjectKey,
    /// Along-road position of the object (m).
    pub x_m: f64,
    /// Signed speed along the road (m/s), positive in the line's direction.
    pub v_mps: f64,
    pub lateral_m: f64,
    #[serde(skip)]
    pub updated: Instant,
    /// Measurement time, Unix ms (from the message), for latency KPIs.
    pub measured_unix_ms: u64,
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
}

/// Projects CAMs and CPM objects onto the road line.
pub struct Projector {
    pub frame: LocalFrame,
    pub road: RoadLine,
}

impl Projector {
    /// A CAM: position → along/lateral; speed along the heading → signed speed along the line.
    pub fn cam(&self, cam: &Cam, now: Instant, measured_unix_ms: u64) -> Option<RoadState> {
        let (e, n) = self.frame.to_local(cam.position.lat_deg, cam.position.lon_deg);
        if !(e.is_finite() && n.is_finite()) {
            return None;
        }
        let on = self.road.project(e, n);
        let v = match (cam.speed_mps, cam.heading_deg) {
            (Some(s), Some(h)) => {
                let h = h.to_radians();
                s * (h.sin() * on.direction.0 + h.cos() * on.direction.1)
            }
            (Some(s), None) if s.abs() < STOPPED_MPS => 0.0,
            _ => return None, // no usable velocity: cannot time the ZoD
        };
        Some(RoadState { key: ObjectKey::V2x { station_id: cam.station_id }, x_m: on.along_m, v_mps: v, lateral_m: on.lateral_m, updated: now, measured_unix_ms })
    }

    /// Every perceived object of a CPM: reference position + (x East, y North) offset, velocity
    /// (vx, vy) projected on the line direction.
    pub fn cpm(&self, cpm: &Cpm, now: Instant, out: &mut Vec<RoadState>) {
        let (pe, pn) = self.frame.to_local(cpm.reference_position.lat_deg, cpm.reference_position.lon_deg);
        let reference_unix_ms = cpm.reference_time.to_unix_ms();
        for o in &cpm.objects {
            let (e, n) = (pe + o.x_m, pn + o.y_m);
            let on = self.road.project(e, n);
            let v = o.velocity_mps.map_or(0.0, |(vx, vy)| vx * on.direction.0 + vy * on.direction.1);
            out.push(RoadState {
                key: ObjectKey::Camera { pole: cpm.station_id, object_id: o.object_id },
                x_m: on.along_m,
                v_mps: v,
                lateral_m: on.lateral_m,
                updated: now,
                measured_unix_ms: reference_unix_ms.saturating_add_signed(o.measurement_delta_ms as i64),
            });
        }
    }
}

/// A fused object with its ZoD timing, as the log line carries it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FusedObject {
    #[serde(flatten)]
    pub key: ObjectKey,
    pub x_m: f64,
    pub v_mps: f64,
    pub t_enter_s: Option<f64>,
    pub t_exit_s: Option<f64>,
    pub inside: bool,
}

/// The latest state of every object, keyed by source identity (kept across cycles).
#[derive(Default)]
pub struct World {
    objects: HashMap<ObjectKey, RoadState>,
    pub last_cpm: Option<Instant>,
    pub last_cam: Option<Instant>,
}

impl World {
    pub fn update(&mut self, s: RoadState) {
        self.objects.insert(s.key, s);
    }

    /// A CPM replaces the pole's whole picture: its objects are the pole's live tracks.
    pub fn update_from_cpm(&mut self, pole: u32, states: &[RoadState], now: Instant, segment: Option<(u8, u8)>) {
        // Only the first segment of a cycle clears the pole's previous objects.
        if segment.is_none_or(|(this, _)| this == 1) {
            self.objects.retain(|k, _| !matches!(k, ObjectKey::Camera { pole: p, .. } if *p == pole));
        }
        for s in states {
            self.objects.insert(s.key, s.clone());
        }
        self.last_cpm = Some(now);
    }

    pub fn len(&self) -> usize {
        self.objects.len()
    }

    pub fn is_empty(&self) -> bool {
        self.objects.is_empty()
    }

    /// Algorithm 1: V2X first, camera objects only if ≥ ε from every V2X object in
    /// (x, v·speed_scale). Objects older than `max_age` are forgotten first; the others are
    /// carried forward to `now` at their speed before gating and timing.
    pub fn fuse(&mut self, now: Instant, max_age: Duration, epsilon: f64, speed_scale_s: f64, zod: &ZoneOfDanger, out: &mut Vec<FusedObject>) {
        out.clear();
        self.objects.retain(|_, s| now.saturating_duration_since(s.updated) <= max_age);
        let mut keys: Vec<&ObjectKey> = self.objects.keys().collect();
        keys.sort();
        let v2x: Vec<&RoadState> = keys.iter().filter(|k| matches!(k, ObjectKey::V2x { .. })).map(|k| &self.objects[*k]).collect();
        let push = |s: &RoadState, out: &mut Vec<FusedObject>| {
            // Dead reckoning to now: a CAM at 2 Hz is up to 0.5 s old, at 10 m/s that is 5 m.
            let x = s.x_m + s.v_mps * now.saturating_duration_since(s.updated).as_secs_f64();
            let on_this_road = zod.covers_lateral(s.lateral_m);
            let t = if on_this_road { zod.timing(x, s.v_mps) } else { ZodTiming { t_enter_s: None, t_exit_s: None } };
            out.push(FusedObject { key: s.key, x_m: x, v_mps: s.v_mps, t_enter_s: t.t_enter_s, t_exit_s: t.t_exit_s, inside: on_this_road && zod.contains(x) });
        };
        for s in &v2x {
            push(s, out);
        }
        for k in keys.iter().filter(|k| matches!(k, ObjectKey::Camera { .. })) {
            let c = &self.objects[*k];
            let far_from_all = v2x.iter().all(|o| {
                let dx = c.x_m - o.x_m;
                let dv = (c.v_mps - o.v_mps) * speed_scale_s;
                (dx * dx + dv * dv).sqrt() >= epsilon
            });
            if far_from_all {
                push(c, out);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use v2x::GeoPosition;

    fn state(key: ObjectKey, x: f64, v: f64) -> RoadState {
        RoadState { key, x_m: x, v_mps: v, lateral_m: 0.0, updated: Instant::now(), measured_unix_ms: 0 }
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
        w.fuse(Instant::now(), Duration::from_secs(2), 5.0, 1.0, &z, &mut out);
        let keys: Vec<ObjectKey> = out.iter().map(|o| o.key).collect();
        // (Created just before `fuse`: dead reckoning moved them by microseconds only.)
        assert_eq!(keys, vec![ObjectKey::V2x { station_id: 7 }, ObjectKey::Camera { pole: 1, object_id: 4 }, ObjectKey::Camera { pole: 1, object_id: 5 }]);
        assert!((out[0].t_enter_s.unwrap() - 35.0_f64 / 9.0).abs() < 1e-3);
    }

    #[test]
    fn stale_objects_are_forgotten() {
        let z = ZoneOfDanger::around(0.0, 50.0);
        let mut w = World::default();
        let mut old = state(ObjectKey::V2x { station_id: 1 }, 0.0, 0.0);
        old.updated = Instant::now() - Duration::from_secs(5);
        w.update(old);
        let mut out = Vec::new();
        w.fuse(Instant::now(), Duration::from_secs(2), 5.0, 1.0, &z, &mut out);
        assert!(out.is_empty() && w.is_empty());
    }

    #[test]
    fn projections_of_cam_and_cpm() {
        let frame = LocalFrame::new(52.0, 10.0);
        let road = RoadLine::new(vec![(-200.0, 0.0), (200.0, 0.0)]).unwrap(); // west → east
        let p = Projector { frame, road };
        let (lat, lon) = frame.to_wgs84(-50.0, 3.0);
        let cam = Cam { station_id: 9, station_type: 5, generation_delta_time: 0, position: GeoPosition::new(lat, lon), heading_deg: Some(90.0), speed_mps: Some(10.0), length_m: None, width_m: None };
        let s = p.cam(&cam, Instant::now(), 0).unwrap();
        assert!((s.x_m - 150.0).abs() < 1e-6 && (s.v_mps - 10.0).abs() < 1e-9 && (s.lateral_m - 3.0).abs() < 1e-6);
        let west = Cam { heading_deg: Some(270.0), ..cam.clone() };
        assert!((p.cam(&west, Instant::now(), 0).unwrap().v_mps + 10.0).abs() < 1e-9);
        // A CPM from a pole 10 m east of the origin: object 30 m further east, moving west.
        let (plat, plon) = frame.to_wgs84(10.0, 0.0);
        let cpm = Cpm {
            station_id: 1001,
            reference_time: v2x::TimestampIts::from_unix_ms(1_797_210_000_000),
            reference_position: GeoPosition::new(plat, plon),
            sensors: vec![],
            objects: vec![v2x::cpm::PerceivedObjectReport {
                object_id: 4,
                measurement_delta_ms: -40,
                x_m: 30.0,
                y_m: 0.0,
                position_confidence_m: 1.0,
                velocity_mps: Some((-12.0, 0.0)),
                velocity_confidence_mps: 1.0,
                age_ms: 0,
                class: v2x::cpm::ObjectClassKind::PASSENGER_CAR,
                class_confidence_pct: 90,
                sensor_ids: vec![1],
            }],
            total_objects: 1,
            segment: None,
        };
        let mut out = Vec::new();
        p.cpm(&cpm, Instant::now(), &mut out);
        assert!((out[0].x_m - 240.0).abs() < 1e-6 && (out[0].v_mps + 12.0).abs() < 1e-9);
        assert_eq!(out[0].measured_unix_ms, 1_797_209_999_960);
    }
}
