//! One moderator, without I/O: inputs come in as events with the time they happen, and each
//! decision cycle is a function of (now, what arrived) → (state, what to do). The live loop
//! ([`crate::runner`]) feeds it from sockets and a wall-clock ticker and carries out what it
//! returns (gesture, DENM repeats, own CAM, log line); nothing in here sleeps, reads a clock
//! or touches a socket.

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime};

use v2x::cam::{self, Cam};
use v2x::merge::MergeSignal;
use v2x::message::{Received, V2xMessage};
use v2x::units::unix_ms;
use v2x::{GeoPosition, TimestampIts};

use crate::beacon::{CamTrigger, Kinematics};
use crate::config::RobotConfig;
use crate::decision::{Decision, DecisionMachine, Outcome, Request, State};
use crate::gesture::GestureCommand;
use crate::log::{LogLine, RxEvent, TxEvent, Via};
use crate::manoeuvre::{Horizon, Manoeuvres, Placement};
use crate::merge::MergeState;
use crate::pose::{PoseSignal, PoseState};
use crate::repeater::{DenmRepeater, RepeaterConfig};
use crate::speed_cap::{CapSource, SpeedCap, SpeedCapState};
use crate::telemetry::ModeratorStats;
use crate::world::{Freshness, FusedObject, FusionParams, Projector, Refused, RoadState, World, ZoneOfDanger};

/// The station type of the robot's CAMs and GN address. A CAM is defined for vehicle and RSU
/// stations only (EN 302 637-2 §4: the basic vehicle container for a vehicle ITS-S, the RSU
/// container for an RSU); a pedestrian station sends VAMs (TS 103 300-3), not CAMs. The robot
/// steps into the lane and receivers must see it there with its heading and speed, which only
/// the vehicle container carries: it declares itself what a road-works flagger or a safety
/// vehicle is in CDD terms, `specialVehicles`.
pub const ROBOT_STATION_TYPE: u8 = cam::station_type::SPECIAL_VEHICLES;

/// What one cycle decided; valid until the next call of [`Moderation::cycle`].
pub struct Cycle {
    pub outcome: Outcome,
    /// A STOP or PASS to show (None = keep doing what it does).
    pub gesture: Option<GestureCommand>,
    /// DENM payloads due for repetition now, with the GeoBroadcast area they came with.
    pub denms: Vec<(Vec<u8>, Option<v2x::framing::GeoArea>)>,
    /// The own CAM (UPER), when one is due.
    pub cam: Option<Vec<u8>>,
    /// The log line L(t) of this cycle, what arrived and what is sent included.
    pub line: LogLine,
}

pub struct Moderation {
    station_id: u32,
    /// Where the robot stands (WGS84), for GeoBroadcast areas.
    robot_lat_lon: (f64, f64),
    projector: Projector,
    zod: ZoneOfDanger,
    road_heading_deg: f64,
    world: World,
    machine: DecisionMachine,
    repeater: Option<DenmRepeater>,
    beacon: Option<CamTrigger>,
    merge: MergeState,
    manoeuvres: Manoeuvres,
    placement: Placement,
    speed_cap: SpeedCap,
    /// When the speed cap last sampled the road (once a second).
    speed_cap_sampled: Option<Instant>,
    speed_cap_sources: [CapSource; 2],
    pose: PoseState,
    path: Vec<v2x::cam::PathPoint>,
    fusion: FusionParams,
    freshness: Freshness,
    start: Instant,
    stats: Arc<ModeratorStats>,
    cpm_states: Vec<RoadState>,
    coverage: Vec<[f64; 2]>,
    fused: Vec<FusedObject>,
    cycle: Cycle,
}

impl Moderation {
    /// A moderator for `cfg`, started at `start`; `merge` carries the replay, if any.
    pub fn new(
        cfg: &RobotConfig,
        merge: MergeState,
        start: Instant,
        stats: Arc<ModeratorStats>,
    ) -> anyhow::Result<Self> {
        let frame = cfg.frame();
        let road = cfg.road().map_err(|e| anyhow::anyhow!("map.road: {e}"))?;
        let robot_on_road = road.project(0.0, 0.0);
        let zod = ZoneOfDanger::around(robot_on_road.along_m, cfg.map.zod_length_m)
            .with_width(robot_on_road.lateral_m, cfg.map.zod_width_m);
        let road_heading_deg = road.heading_at(robot_on_road.along_m);
        let repeater = cfg.repeater.enabled.then(|| {
            DenmRepeater::new(RepeaterConfig {
                own_station_id: cfg.station_id,
                min_interval: Duration::from_millis(cfg.repeater.min_interval_ms),
                hop_limit: cfg.repeater.hop_limit,
                robot_lat_deg: cfg.map.robot[0],
                robot_lon_deg: cfg.map.robot[1],
                relevance_m: cfg.repeater.relevance_m,
                near_area_m: cfg.repeater.near_area_m,
            })
        });
        stats.cpm_age_ms.store(u64::MAX, Ordering::Relaxed);
        for a in stats.approach_needed_m.iter() {
            a.store(u64::MAX, Ordering::Relaxed);
        }
        let outcome = Outcome { state: State::Safe, decision: Decision::Hold, reason: String::new() };
        Ok(Self {
            station_id: cfg.station_id,
            robot_lat_lon: (cfg.map.robot[0], cfg.map.robot[1]),
            projector: Projector { frame, road },
            zod,
            road_heading_deg,
            world: World::default(),
            machine: DecisionMachine::new(cfg.decision_config()),
            repeater,
            beacon: cfg.cam.enabled.then(CamTrigger::default),
            merge,
            manoeuvres: cfg.manoeuvres().map_err(|e| anyhow::anyhow!("map.road: {e}"))?,
            placement: Placement::new(cfg.placement()),
            speed_cap: SpeedCap::new(cfg.fusion.speed_cap_params(), SpeedCapState::default()),
            speed_cap_sampled: None,
            speed_cap_sources: [CapSource::Default; 2],
            pose: PoseState::new(
                frame,
                Duration::from_secs_f64(cfg.pose.stale_after_s),
                cfg.pose.listen.is_some() || cfg.ros.pose_topic.is_some(),
            ),
            path: Vec::with_capacity(40),
            fusion: cfg.fusion_params(),
            freshness: cfg.freshness(),
            start,
            stats,
            cpm_states: Vec::with_capacity(64),
            coverage: Vec::with_capacity(8),
            fused: Vec::with_capacity(64),
            cycle: Cycle {
                line: LogLine {
                    t_ms: 0,
                    t_s: 0.0,
                    state: outcome.state,
                    decision: outcome.decision,
                    reason: String::new(),
                    merge: false,
                    cpm_age_s: None,
                    zod,
                    objects: Vec::with_capacity(64),
                    rx: Vec::with_capacity(64),
                    tx: Vec::with_capacity(16),
                    pose_fallback: None,
                    horizon: None,
                },
                outcome,
                gesture: None,
                denms: Vec::new(),
                cam: None,
            },
        })
    }

    pub fn zod(&self) -> &ZoneOfDanger {
        &self.zod
    }

    pub fn manoeuvres(&self) -> &Manoeuvres {
        &self.manoeuvres
    }

    /// What the site's speed cap has learned (the runner persists it).
    pub fn speed_cap_state(&self) -> &SpeedCapState {
        self.speed_cap.state()
    }

    /// Starts from what an earlier run learned (the runner loads it from
    /// `fusion.speed_cap_state`).
    pub fn load_speed_cap(&mut self, state: SpeedCapState) {
        self.speed_cap.merge(&state);
        self.apply_speed_cap();
    }

    /// The lanes' caps into the threat model; the log says when a lane's cap changes source.
    fn apply_speed_cap(&mut self) {
        let (a, b) = (self.speed_cap.cap(1.0), self.speed_cap.cap(-1.0));
        for (i, (cap, src)) in [a, b].into_iter().enumerate() {
            if src != self.speed_cap_sources[i] {
                let dir = if i == 0 { 1.0 } else { -1.0 };
                let lane = if i == 0 { "along" } else { "against" };
                let n = self.speed_cap.samples(dir);
                match src {
                    CapSource::Measured => tracing::info!(
                        "speed cap of the lane {lane} the road line: {cap:.1} m/s, learned from {n} measured speeds (never below the limit)"
                    ),
                    CapSource::Default => tracing::info!(
                        "speed cap of the lane {lane} the road line: {cap:.1} m/s, the limit x factor ({n} measured speeds, too few to learn from)"
                    ),
                }
                self.speed_cap_sources[i] = src;
            }
        }
        self.fusion.threat.lane_cap_mps = Some([a.0, b.0]);
    }

    /// A V2X message that arrived at `now` (`now_sys` on the wall clock).
    pub fn on_message(&mut self, msg: &Received<'_>, now: Instant, now_sys: SystemTime) {
        self.on_message_via(msg, Via::Obu, now, now_sys);
    }

    /// A received message, with the path it came by (for the log).
    pub fn on_message_via(&mut self, msg: &Received<'_>, via: Via, now: Instant, now_sys: SystemTime) {
        let t_rx_ms = unix_ms(now_sys);
        // A GeoBroadcast for an area the robot is not in is not for it (EN 302 636-4-1
        // §10.3.11.3: outside the area a station forwards, it does not deliver). DENMs go to the
        // repeater, whose relevance rule allows a margin around the area.
        let area = msg.gn.as_ref().and_then(|g| g.destination_area);
        if !matches!(msg.message, V2xMessage::Denm { .. })
            && area.is_some_and(|a| !a.contains(self.robot_lat_lon.0, self.robot_lat_lon.1))
        {
            self.stats.rx_outside_area.fetch_add(1, Ordering::Relaxed);
            return;
        }
        let event = match &msg.message {
            V2xMessage::Cpm { cpm, .. } => {
                self.stats.cpms.fetch_add(1, Ordering::Relaxed);
                self.cpm_states.clear();
                let (too_old, future) = self.projector.cpm(cpm, now, now_sys, &self.freshness, &mut self.cpm_states);
                self.count_refused(too_old, future);
                // The CPM itself counts as fresh perception only if its reference time does.
                match self.freshness.measured_at(cpm.reference_time.to_system_time(), now, now_sys) {
                    Ok(measured) => {
                        self.world.update_from_cpm(&self.cpm_states, measured, &self.fusion);
                        self.projector.coverage(cpm, &mut self.coverage);
                        self.world.update_coverage(cpm.station_id, measured, &self.coverage);
                    }
                    Err(r) => self.count_refused(usize::from(r == Refused::TooOld), usize::from(r == Refused::Future)),
                }
                RxEvent::Cpm {
                    station: cpm.station_id,
                    t_rx_ms,
                    via,
                    ref_ms: cpm.reference_time.to_unix_ms(),
                    objects: cpm.objects.len(),
                    refused: too_old + future,
                }
            }
            V2xMessage::Cam { cam } => {
                if cam.station_id == self.station_id {
                    return;
                }
                self.stats.cams.fetch_add(1, Ordering::Relaxed);
                let refused = match self.projector.cam(cam, now, now_sys, &self.freshness) {
                    Ok(state) => {
                        if let Some(s) = state {
                            self.world.update(s);
                        }
                        self.world.last_cam = Some(now);
                        None
                    }
                    Err(r) => {
                        self.count_refused(usize::from(r == Refused::TooOld), usize::from(r == Refused::Future));
                        Some(r)
                    }
                };
                let finite = |v: f64| v.is_finite().then_some(v);
                RxEvent::Cam {
                    station: cam.station_id,
                    t_rx_ms,
                    via,
                    gdt: cam.generation_delta_time,
                    lat: finite(cam.position.lat_deg),
                    lon: finite(cam.position.lon_deg),
                    speed_mps: cam.speed_mps,
                    heading_deg: cam.heading_deg,
                    refused,
                }
            }
            V2xMessage::Denm { denm } => {
                self.stats.denms.fetch_add(1, Ordering::Relaxed);
                let taken = self.repeater.as_mut().map(|r| {
                    r.on_received(denm, msg.payload, msg.gn.as_ref(), TimestampIts::from_system_time(now_sys))
                });
                RxEvent::Denm {
                    station: denm.station_id,
                    t_rx_ms,
                    via,
                    action: (denm.action_id.originating_station_id, denm.action_id.sequence_number),
                    cause: denm.cause,
                    repeater: taken,
                }
            }
        };
        self.cycle.line.rx.push(event);
    }

    /// A pose datagram that arrived at `now`.
    pub fn on_pose(&mut self, pose: &PoseSignal, now: Instant) {
        self.pose.on_signal(pose, now);
    }

    /// A merge datagram that arrived at `now`.
    pub fn on_merge_signal(&mut self, signal: &MergeSignal, now: Instant) {
        self.merge.on_signal(signal, now);
    }

    /// One decision cycle at `now`: fuse, time the ZoD, decide, and say what to send. Clears
    /// what the previous cycle returned.
    pub fn cycle(&mut self, now: Instant, now_sys: SystemTime) -> &Cycle {
        let t_ms = unix_ms(now_sys);
        let since_s = now.saturating_duration_since(self.start).as_secs_f64();
        self.stats.cycles.fetch_add(1, Ordering::Relaxed);
        // The site's speeds, one per road user and second, teach the cap.
        if self.speed_cap_sampled.is_none_or(|t| now.saturating_duration_since(t) >= Duration::from_secs(1)) {
            self.speed_cap_sampled = Some(now);
            let cap = &mut self.speed_cap;
            self.world.measured_speeds(now, self.fusion.max_age, |dir, v| cap.observe(dir, v));
            self.apply_speed_cap();
        }
        self.world.fuse(now, &self.fusion, &self.zod, &mut self.fused);
        let merging = self.merge.active(now, since_s);
        let (pose, pose_fallback) = self.pose.current(now);
        self.robot_lat_lon = (pose.lat_deg, pose.lon_deg);
        if let Some(r) = self.repeater.as_mut() {
            r.set_robot_position(pose.lat_deg, pose.lon_deg);
        }
        self.stats.pose_fallback.store(u64::from(pose_fallback.is_some()), Ordering::Relaxed);
        // The request's horizon: its manoeuvre's clearing time, what is left of the robot's
        // walk to its blocking position, and the gesture.
        let reach_s = self.placement.reach_s(now, merging);
        let area = self.manoeuvres.area(self.merge.manoeuvre());
        let horizon = merging.then_some(Horizon {
            manoeuvre: area.manoeuvre,
            clearing_s: area.clearing_s,
            reach_s,
            gesture_s: self.placement.gesture_s(),
        });
        let request = horizon.map(|h| Request { horizon_s: h.total_s(), directions: area.directions });
        let outcome = self.machine.step(now, &self.fused, request, self.world.last_cpm);
        self.count_coverage(now);
        self.count(&outcome, merging, now);
        let c = &mut self.cycle;
        c.gesture = GestureCommand::from_decision(outcome.decision, &outcome.reason, t_ms);
        c.line.tx.clear();
        c.denms.clear();
        if let Some(r) = self.repeater.as_mut() {
            r.due(now, TimestampIts::from_system_time(now_sys), &mut c.denms);
            c.line.tx.extend(c.denms.iter().map(|(p, _)| TxEvent::Denm { t_ms, bytes: p.len() }));
        }
        let cam = self.own_cam_if_due(now, now_sys, &pose);
        self.cycle.line.pose_fallback = pose_fallback;
        let c = &mut self.cycle;
        c.cam = match cam {
            Some((bytes, gdt)) => {
                c.line.tx.push(TxEvent::Cam { t_ms, gdt });
                Some(bytes)
            }
            None => None,
        };
        let cpm_age_s =
            self.world.last_cpm.map(|t| (now.saturating_duration_since(t).as_secs_f64() * 1000.0).round() / 1000.0);
        let l = &mut c.line;
        (l.t_ms, l.t_s, l.state, l.decision, l.merge, l.cpm_age_s) =
            (t_ms, (since_s * 1000.0).round() / 1000.0, outcome.state, outcome.decision, merging, cpm_age_s);
        l.horizon = horizon;
        l.reason.clone_from(&outcome.reason);
        l.objects.clone_from(&self.fused);
        c.outcome = outcome;
        &self.cycle
    }

    /// Forgets what the last cycle received (call after its log line is written).
    pub fn end_cycle(&mut self) {
        self.cycle.line.rx.clear();
    }

    /// What the poles perceive on each approach against what the longest horizon in place of a
    /// manoeuvre crossing it needs at the lane's cap (health says when it is too little).
    fn count_coverage(&self, now: Instant) {
        let have = self.world.approach_coverage(now, &self.fusion, &self.zod);
        for (i, dir) in [1.0, -1.0].into_iter().enumerate() {
            let horizon = v2x::merge::Manoeuvre::ALL
                .iter()
                .map(|&m| self.manoeuvres.area(Some(m)))
                .filter(|a| a.directions.includes(Some(dir)))
                .map(|a| a.clearing_s + self.placement.gesture_s())
                .fold(0.0, f64::max);
            let lane = self.fusion.threat.for_direction(dir);
            let need =
                horizon * if lane.max_speed_mps.is_finite() { lane.max_speed_mps } else { lane.unknown_speed_mps };
            self.stats.approach_perceived_m[i].store(have[i].perceived_m.max(0.0) as u64, Ordering::Relaxed);
            self.stats.approach_needed_m[i].store(need.ceil() as u64, Ordering::Relaxed);
        }
    }

    fn count_refused(&self, too_old: usize, future: usize) {
        self.stats.rx_too_old.fetch_add(too_old as u64, Ordering::Relaxed);
        self.stats.rx_future.fetch_add(future as u64, Ordering::Relaxed);
    }

    fn count(&self, outcome: &Outcome, merging: bool, now: Instant) {
        let s = &self.stats;
        s.state.store(u64::from(outcome.state == State::Danger), Ordering::Relaxed);
        s.merge.store(u64::from(merging), Ordering::Relaxed);
        s.cpm_age_ms.store(
            self.world.last_cpm.map_or(u64::MAX, |t| now.saturating_duration_since(t).as_millis() as u64),
            Ordering::Relaxed,
        );
        match outcome.decision {
            Decision::Stop => s.stops.fetch_add(1, Ordering::Relaxed),
            Decision::Pass => s.passes.fetch_add(1, Ordering::Relaxed),
            Decision::Hold => 0,
        };
    }

    /// The own CAM when EN 302 637-2's triggers say one is due, from the robot's pose (live,
    /// or the standby point as the fallback) — never from where it is about to go.
    fn own_cam_if_due(
        &mut self,
        now: Instant,
        now_sys: SystemTime,
        pose: &crate::pose::Pose,
    ) -> Option<(Vec<u8>, u16)> {
        let beacon = self.beacon.as_mut()?;
        // The triggers compare kinematics (EN 302 637-2 §6.1.3); a heading or speed nobody
        // measured counts as the road's heading and standing still there, never in the CAM.
        let heading = pose.heading_deg.unwrap_or(self.road_heading_deg);
        if !beacon.due(
            now,
            Kinematics {
                east_m: pose.east_m,
                north_m: pose.north_m,
                heading_deg: heading,
                speed_mps: pose.speed_mps.unwrap_or(0.0),
            },
        ) {
            return None;
        }
        let path_history = if beacon.low_frequency_due(now) {
            self.pose.path_history(now, &mut self.path);
            Some(self.path.clone())
        } else {
            None
        };
        let gdt = TimestampIts::from_system_time(now_sys).generation_delta_time();
        let c = Cam {
            station_id: self.station_id,
            station_type: ROBOT_STATION_TYPE,
            generation_delta_time: gdt,
            position: GeoPosition::new(pose.lat_deg, pose.lon_deg),
            // What the pose feed measured, or unavailable (CDD 3601 / 127 / 16383).
            heading_deg: pose.heading_deg,
            heading_confidence_deg: pose.heading_confidence_deg,
            speed_mps: pose.speed_mps,
            speed_confidence_mps: pose.speed_confidence_mps,
            length_m: None,
            width_m: None,
            path_history,
        };
        match cam::encode_cam(&c) {
            Ok(bytes) => Some((bytes, gdt)),
            Err(e) => {
                tracing::warn!("own CAM: {e}");
                None
            }
        }
    }
}
