//! `moderator simulate`: the seed paper's V2X experiment, in virtual time. The simulator plays
//! the world (a connected car sending CAMs, the pole sending CPMs with latency and loss, an RSU
//! sending roadworks DENMs, a local road user signalling a merge) and a simple radio (range +
//! loss decides who hears whom); the moderator's real decision cycle runs on a virtual clock
//! ([`crate::harness`]), every message through the real encoder, GN framing and decoder. A run
//! of 24 s takes milliseconds. Nothing is tuned to reproduce the paper's numbers.

use std::collections::VecDeque;
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, SystemTime};

use crate::pole::SeenObject;
use anyhow::{anyhow, Context};
use serde::{Deserialize, Serialize};
use v2x::cam::{self, Cam};
use v2x::cpm::{self, Cpm, CpmEncoding, ObjectClassKind};
use v2x::denm::{self, ActionId, Denm, DenmVersion};
use v2x::framing::{Framing, GnSource, MessageKind};
use v2x::{GeoPosition, TimestampIts};

use crate::harness::{VirtualRobot, VIRTUAL_EPOCH_UNIX_MS};
use crate::kpi::{self, Kpis};
use crate::world::{Kind, Motion, RoadUser};
use moderator::config::RobotConfig;
use moderator::geo::{LocalFrame, RoadLine};
use moderator::gesture::{GestureCommand, GestureSink, SinkSpec};
use moderator::ros::{InputDecoder, RosLink, RosLinkConfig};
use moderator::telemetry::ModeratorStats;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Seconds the whole run lasts.
    pub duration_s: f64,
    /// The robot's standby position, WGS84 [lat, lon]; all other positions are local metres
    /// (east, north) from it.
    pub origin: [f64; 2],
    /// Main road centre line, local metres, in the car's direction of travel.
    pub road: Vec<[f64; 2]>,
    #[serde(default = "d50")]
    pub zod_length_m: f64,
    #[serde(default = "d50")]
    pub zod_width_m: f64,
    /// The seed paper's single horizon (τ_th): given to the robot as the clearing time of every
    /// manoeuvre, with no walk and no gesture on top, so that the replication decides as the
    /// paper's robot did.
    #[serde(default = "default_tau_th_s")]
    pub tau_th_s: f64,
    pub car: CarSection,
    pub pole: PoleSection,
    pub merge: MergeSection,
    pub rsu: RsuSection,
    pub radio: RadioSection,
}
fn d50() -> f64 {
    50.0
}
fn default_tau_th_s() -> f64 {
    5.0
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CarSection {
    pub station_id: u32,
    /// Straight-line distance from the robot at the start (the car starts on the road, on the
    /// side it comes from).
    pub start_distance_m: f64,
    /// Distance driven along the road, and in how long (seed paper: 185.5 m in 19.82 s).
    pub distance_m: f64,
    pub drive_s: f64,
    /// Seconds of acceleration at the start and braking at the end (trapezoid profile).
    pub ramp_s: f64,
    pub start_s: f64,
    pub cam_hz: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoleSection {
    pub station_id: u32,
    pub position: [f64; 2],
    pub cpm_hz: f64,
    pub latency_ms: u64,
    pub loss: f64,
    /// The cameras see the road up to this far from the pole.
    pub camera_range_m: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MergeSection {
    pub start_s: f64,
    pub end_s: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RsuSection {
    pub station_id: u32,
    pub position: [f64; 2],
    pub denm_interval_s: f64,
    pub cause_code: u8,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RadioSection {
    pub range_m: f64,
    pub loss: f64,
    pub seed: u64,
}

impl Scenario {
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("scenario {}", path.display()))?;
        let s: Scenario = toml::from_str(&text).map_err(|e| anyhow!("scenario {}: {e}", path.display()))?;
        let bad = |k: &str, why: &str| anyhow!("scenario {}: key `{k}`: {why}", path.display());
        if s.road.len() < 2 {
            return Err(bad("road", "needs at least 2 points"));
        }
        if !(s.car.drive_s > 2.0 * s.car.ramp_s && s.car.ramp_s >= 0.0) {
            return Err(bad("car.ramp_s", "must be at least 0 and less than half of car.drive_s"));
        }
        for (k, v) in [
            ("car.cam_hz", s.car.cam_hz),
            ("pole.cpm_hz", s.pole.cpm_hz),
            ("rsu.denm_interval_s", s.rsu.denm_interval_s),
            ("radio.range_m", s.radio.range_m),
            ("duration_s", s.duration_s),
        ] {
            if !(v > 0.0) {
                return Err(bad(k, "must be positive"));
            }
        }
        for (k, v) in [("pole.loss", s.pole.loss), ("radio.loss", s.radio.loss)] {
            if !(0.0..1.0).contains(&v) {
                return Err(bad(k, "must be within [0, 1)"));
            }
        }
        Ok(s)
    }
}

impl CarSection {
    /// The car in the one world model: a trip from rest to rest along the road, from `s0_m`
    /// (along the road from its first point) at `start_s`.
    pub fn road_user(&self, s0_m: f64) -> RoadUser {
        RoadUser {
            id: 1,
            kind: Kind::Car,
            direction: 1.0,
            x0_m: s0_m,
            appears_s: self.start_s,
            speed_mps: 0.0,
            motion: Motion::Trip { distance_m: self.distance_m, drive_s: self.drive_s, ramp_s: self.ramp_s },
            cam_hz: Some(self.cam_hz),
            cam_phase_s: 0.0,
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct SimReport {
    pub kpis: Kpis,
    pub zod_intervals: Vec<[f64; 2]>,
    pub stop_intervals: Vec<[f64; 2]>,
    pub denm_heard_by_car_via: Vec<&'static str>,
    /// What the scenario geometry gives (for the README's comparison).
    pub car_start_distance_m: f64,
    pub car_end_distance_m: f64,
    pub rsu_distance_from_robot_m: f64,
    pub rsu_distance_from_car_start_m: f64,
    /// With a rosbridge gesture sink: (delivered, not delivered) as the link counted them.
    pub gestures_delivered: Option<(u64, u64)>,
    /// Unix ms of virtual second 0 (the log's times count from here).
    pub epoch_unix_ms: u64,
}

fn dist(a: (f64, f64), b: (f64, f64)) -> f64 {
    ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt()
}

/// The robot's config for a scenario (the map from the scenario's geometry).
fn robot_config(s: &Scenario, frame: &LocalFrame, work_dir: &Path) -> anyhow::Result<RobotConfig> {
    let to_ll = |p: [f64; 2]| frame.to_wgs84(p[0], p[1]);
    let road_ll: Vec<String> = s.road.iter().map(|p| to_ll(*p)).map(|(a, b)| format!("[{a:.9}, {b:.9}]")).collect();
    let robot_cfg = format!(
        "station_id = 4242\n[obu]\nlisten = \"udp://127.0.0.1:9\"\nsend = \"udp://127.0.0.1:9\"\nframing = \"gn\"\n\
         [map]\nrobot = [{:.9}, {:.9}]\nroad = [{}]\nzod_length_m = {}\nzod_width_m = {}\n[decision]\nstandby_to_block_s = 0.0\ngesture_s = 0.0\n[manoeuvre]\nright_turn_s = {h}\nleft_turn_s = {h}\ncrossing_s = {h}\npedestrian_crossing_s = {h}\ncyclist_crossing_s = {h}\n[fusion]\nopen_ends = false\n",
        s.origin[0],
        s.origin[1],
        road_ll.join(", "),
        s.zod_length_m,
        s.zod_width_m,
        h = s.tau_th_s,
    );
    let cfg_path = work_dir.join("robot.toml");
    std::fs::write(&cfg_path, &robot_cfg).with_context(|| format!("simulate --out {}", work_dir.display()))?;
    Ok(RobotConfig::load(&cfg_path)?)
}

/// Runs the scenario against the moderator in virtual time (10 ms steps; every message
/// through the real encoder, GN framing and decoder) and returns the KPIs and intervals.
/// `work_dir` receives the moderator's log (`moderator.jsonl`), its config and the plot.
pub fn run(s: &Scenario, work_dir: &Path) -> anyhow::Result<SimReport> {
    run_with(s, work_dir, &SimOptions::default())
}

/// How `moderator simulate` runs besides virtual time.
#[derive(Debug, Clone, Default)]
pub struct SimOptions {
    /// Pace virtual time to the wall clock (virtual second 0 = now), so that the gestures'
    /// decision times are real times and a sink's latency can be measured.
    pub realtime: bool,
    /// Also send every STOP/PASS to this sink (`udp://HOST:PORT` or `ws://HOST:PORT/TOPIC`
    /// for rosbridge), as the live loop does.
    pub gesture_sink: Option<SinkSpec>,
    /// With `realtime`: publish every message the robot hears (car CAMs, pole CPMs, RSU
    /// DENMs) to this broker on its sender's tile topic, so that a live moderator can be fed
    /// the same run over MQTT.
    pub mqtt: Option<String>,
    /// With `realtime`: send the local road user's merge signal to this UDP address too.
    pub merge_to: Option<std::net::SocketAddr>,
}

/// The scenario's world on a broker: one link for all of its senders (each message on its
/// own sender's topic), with the runtime it runs on.
struct SimBroker {
    rt: tokio::runtime::Runtime,
    link: Option<v2x::broker::BrokerLink>,
    topics: v2x::broker::Topics,
}

impl SimBroker {
    fn open(url: &str) -> anyhow::Result<Self> {
        let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build()?;
        let cfg = v2x::mqtt::MqttConfig { url: Some(url.to_string()), ..Default::default() };
        let options = cfg
            .options("moderator-simulate", None, |p: &str| std::path::PathBuf::from(p))
            .map_err(|e| anyhow!("simulate --mqtt: {e}"))?;
        let link = {
            let _g = rt.enter();
            v2x::mqtt::spawn(options, 4_096, None, Vec::new(), Arc::new(Default::default()))
        };
        let deadline = std::time::Instant::now() + Duration::from_secs(5);
        while !link.stats().is_connected() {
            if std::time::Instant::now() > deadline {
                return Err(anyhow!("simulate --mqtt {url}: no connection within 5 s"));
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        Ok(Self { rt, link: Some(link), topics: cfg.topics() })
    }

    fn publish(&self, kind: MessageKind, bytes: &[u8], src: &GnSource) {
        if let Some(l) = &self.link {
            l.publish(
                &self.topics.message(kind, src.position.lat_deg, src.position.lon_deg, src.station_id),
                bytes,
                v2x::broker::kind_qos(kind),
                false,
            );
        }
    }

    fn finish(mut self) {
        if let Some(l) = self.link.take() {
            self.rt.block_on(l.close(None, Duration::from_secs(2)));
        }
    }
}

/// The gesture sink of a simulated run, with the runtime its I/O runs on.
struct SimSink {
    rt: tokio::runtime::Runtime,
    ros: Option<RosLink>,
    other: Option<GestureSink>,
    stats: Arc<ModeratorStats>,
}

impl SimSink {
    fn open(spec: &SinkSpec) -> anyhow::Result<Self> {
        let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build()?;
        let stats = Arc::new(ModeratorStats::default());
        let (ros, other) = match spec {
            SinkSpec::Rosbridge { url, topic } => {
                let _g = rt.enter();
                let inputs = InputDecoder {
                    pose: None,
                    pose_frame: String::new(),
                    anchor: LocalFrame::new(0.0, 0.0),
                    x_heading_deg: 90.0,
                    merge: None,
                };
                let cfg = RosLinkConfig {
                    url: url.clone(),
                    gesture_topic: Some(topic.clone()),
                    state_topic: None,
                    state_every: Duration::from_secs(1),
                    inputs,
                };
                (Some(RosLink::spawn(cfg, stats.ros.clone())), None)
            }
            SinkSpec::Udp(_) => (None, Some(rt.block_on(GestureSink::open(spec))?)),
            SinkSpec::Log | SinkSpec::Ros => {
                return Err(anyhow!("simulate --gesture-sink: give udp://HOST:PORT or ws://HOST:PORT/TOPIC"))
            }
        };
        Ok(Self { rt, ros, other, stats })
    }

    fn send(&mut self, cmd: &GestureCommand) {
        if let Some(r) = &self.ros {
            r.send_gesture(cmd);
        }
        if let Some(o) = self.other.as_mut() {
            if let Err(e) = self.rt.block_on(o.send(cmd)) {
                tracing::warn!("gesture: {e}");
            }
        }
    }

    /// Waits until the link delivered (or gave up on) every gesture; returns (delivered, not).
    fn finish(self) -> (u64, u64) {
        if let Some(r) = self.ros {
            self.rt.block_on(r.close(Duration::from_secs(3)));
        }
        use std::sync::atomic::Ordering::Relaxed;
        (self.stats.ros.gestures_delivered.load(Relaxed), self.stats.ros.gestures_undelivered.load(Relaxed))
    }
}

/// The seed run's senders on their schedules — the car's CAMs, the pole's CPMs (after latency
/// and loss), the RSU's DENMs and the local road user's merge signal — with packet loss from
/// the one seeded PRNG, so runs repeat.
struct Senders<'a> {
    s: &'a Scenario,
    frame: &'a LocalFrame,
    rng: crate::rng::Rng,
    cpm_queue: VecDeque<(f64, Vec<u8>)>,
    next_cam: f64,
    next_cpm: f64,
    next_denm: f64,
    next_merge: f64,
    denm_bytes: Vec<u8>,
    /// Who the car heard each RSU DENM from ("rsu" directly, "robot" repeated).
    heard_via: Vec<&'static str>,
}

impl<'a> Senders<'a> {
    fn new(s: &'a Scenario, frame: &'a LocalFrame, denm_bytes: Vec<u8>) -> Self {
        Self {
            s,
            frame,
            rng: crate::rng::Rng::new(s.radio.seed),
            cpm_queue: VecDeque::new(),
            next_cam: s.car.start_s,
            next_cpm: 0.0,
            next_denm: 0.0,
            next_merge: s.merge.start_s,
            denm_bytes,
            heard_via: Vec::new(),
        }
    }

    fn gn_src(&self, id: u32, ty: u8, p: (f64, f64)) -> GnSource {
        let (a, b) = self.frame.to_wgs84(p.0, p.1);
        GnSource::new(id, ty, GeoPosition::new(a, b))
    }

    /// What is due at `t`, with the car at `car` = (position, speed, heading).
    fn step(
        &mut self,
        t: f64,
        car: ((f64, f64), f64, f64),
        bot: &mut VirtualRobot,
        deliver: &impl Fn(&mut VirtualRobot, f64, MessageKind, &[u8], &GnSource) -> anyhow::Result<()>,
        merge_to: Option<(&std::net::UdpSocket, std::net::SocketAddr)>,
    ) -> anyhow::Result<()> {
        let (s, robot) = (self.s, (0.0, 0.0));
        let (_, now_sys) = bot.clock(t);
        let (cp, v, heading) = car;
        // Car CAMs, heard by the robot if in range.
        if t >= self.next_cam {
            self.next_cam += 1.0 / s.car.cam_hz;
            if dist(cp, robot) <= s.radio.range_m && self.rng.unit() >= s.radio.loss {
                let c = car_cam(s, self.frame, cp, v, heading, now_sys);
                deliver(bot, t, MessageKind::Cam, &cam::encode_cam(&c)?, &self.gn_src(s.car.station_id, 5, cp))?;
            }
        }
        // Pole CPMs: the car as the cameras see it, after latency and loss.
        if t >= self.next_cpm {
            self.next_cpm += 1.0 / s.pole.cpm_hz;
            let c = pole_cpm(s, self.frame, cp, v, heading, now_sys);
            if self.rng.unit() >= s.pole.loss {
                self.cpm_queue
                    .push_back((t + s.pole.latency_ms as f64 / 1000.0, cpm::encode_cpm(&c, CpmEncoding::Conformant)?));
            }
        }
        let pole_pos = (s.pole.position[0], s.pole.position[1]);
        while self.cpm_queue.front().is_some_and(|(due, _)| *due <= t + 1e-9) {
            let (_, b) = self.cpm_queue.pop_front().expect("checked");
            deliver(bot, t, MessageKind::Cpm, &b, &self.gn_src(s.pole.station_id, 15, pole_pos))?;
        }
        // RSU DENMs: to the robot if in range; the car hears them directly only in range.
        let rsu_pos = (s.rsu.position[0], s.rsu.position[1]);
        if t >= self.next_denm {
            self.next_denm += s.rsu.denm_interval_s;
            if dist(rsu_pos, robot) <= s.radio.range_m && self.rng.unit() >= s.radio.loss {
                deliver(bot, t, MessageKind::Denm, &self.denm_bytes, &self.gn_src(s.rsu.station_id, 15, rsu_pos))?;
            }
            if t >= s.car.start_s && dist(rsu_pos, cp) <= s.radio.range_m && self.rng.unit() >= s.radio.loss {
                self.heard_via.push("rsu");
            }
        }
        // The local road user at the gate.
        if t >= self.next_merge && t <= s.merge.end_s {
            self.next_merge += 0.1;
            bot.merge_signal(t);
            if let Some((sock, to)) = merge_to {
                let _ = sock.send_to(br#"{"merge": true}"#, to);
            }
        }
        Ok(())
    }
}

/// [`run`] with options: paced to the wall clock, gestures to a sink.
pub fn run_with(s: &Scenario, work_dir: &Path, opt: &SimOptions) -> anyhow::Result<SimReport> {
    let frame = LocalFrame::new(s.origin[0], s.origin[1]);
    let road =
        RoadLine::new(s.road.iter().map(|p| (p[0], p[1])).collect()).map_err(|e| anyhow!("scenario road: {e}"))?;
    let robot = (0.0, 0.0);
    let car_s0 = start_along_m(&road, robot, s.car.start_distance_m);
    let cfg = robot_config(s, &frame, work_dir)?;
    let cycle_s = cfg.decision.cycle_ms as f64 / 1000.0;
    let epoch_unix_ms =
        if opt.realtime { v2x::units::unix_ms(std::time::SystemTime::now()) } else { VIRTUAL_EPOCH_UNIX_MS };
    let mut bot = VirtualRobot::starting_at(&cfg, Framing::Gn, v2x::units::from_unix_ms(epoch_unix_ms))?;
    let (mut sink, broker, merge_out) = open_outputs(opt)?;
    let deliver =
        |bot: &mut VirtualRobot, t: f64, kind: MessageKind, bytes: &[u8], src: &GnSource| -> anyhow::Result<()> {
            if let Some(b) = &broker {
                b.publish(kind, bytes, src);
            }
            bot.deliver(t, kind, bytes, src)
        };
    let wall_start = std::time::Instant::now();
    let robot_src = GnSource::new(
        cfg.station_id,
        moderator::moderation::ROBOT_STATION_TYPE,
        GeoPosition::new(s.origin[0], s.origin[1]),
    );

    let mut lines = Vec::with_capacity((s.duration_s / cycle_s) as usize + 1);
    let mut next_cycle = cycle_s;
    let car = s.car.road_user(car_s0);
    let car_pos = |t: f64| -> ((f64, f64), f64, f64) {
        // Before its start the car waits at its start point.
        let (sp, v) = car.state(t).unwrap_or((car_s0, 0.0));
        (road.point_at(sp), v, road.heading_at(sp))
    };
    let rsu_pos = (s.rsu.position[0], s.rsu.position[1]);
    let (_, start_sys) = bot.clock(0.0);
    let mut senders =
        Senders::new(s, &frame, denm::encode_denm(&rsu_denm(s, &frame, TimestampIts::from_system_time(start_sys)))?);
    let merge_to = merge_out.as_ref().zip(opt.merge_to);
    let steps = (s.duration_s / 0.01).round() as u64;
    for step in 0..steps {
        let t = step as f64 * 0.01;
        if opt.realtime {
            let due = Duration::from_secs_f64(t);
            if let Some(wait) = due.checked_sub(wall_start.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        let car = car_pos(t);
        senders.step(t, car, &mut bot, &deliver, merge_to)?;
        if t + 1e-9 >= next_cycle {
            next_cycle += cycle_s;
            let c = bot.cycle(t);
            lines.push(c.line.clone());
            if let (Some(k), Some(cmd)) = (sink.as_mut(), c.gesture.as_ref()) {
                k.send(cmd);
            }
            let sent = c.denms.clone();
            bot.end_cycle();
            // What the robot repeats: who hears it? (The car, if in range of the robot.)
            for (p, area) in &sent {
                if bot.on_air(t, MessageKind::Denm, p, area.as_ref(), &robot_src)
                    && t >= s.car.start_s
                    && dist(car.0, robot) <= s.radio.range_m
                    && senders.rng.unit() >= s.radio.loss
                {
                    senders.heard_via.push("robot");
                }
            }
        }
    }
    let heard_via = senders.heard_via;
    let gestures_delivered = sink.map(SimSink::finish);
    if let Some(b) = broker {
        b.finish();
    }
    write_log(&lines, &work_dir.join("moderator.jsonl"))?;
    let report = kpi::from_lines(&lines, Some(s.car.station_id), Some(epoch_unix_ms));
    kpi::plot(&report.timeline, &work_dir.join("timeline.png"))?;
    let car_start = road.point_at(car_s0);
    let car_end = car_pos(s.car.start_s + s.car.drive_s + 1.0).0;
    Ok(SimReport {
        kpis: report.kpis,
        zod_intervals: report.timeline.zod_intervals,
        stop_intervals: report.timeline.stop_intervals,
        denm_heard_by_car_via: heard_via,
        car_start_distance_m: dist(car_start, robot),
        car_end_distance_m: dist(car_end, robot),
        rsu_distance_from_robot_m: dist(rsu_pos, robot),
        rsu_distance_from_car_start_m: dist(rsu_pos, car_start),
        gestures_delivered,
        epoch_unix_ms,
    })
}

/// Where a run's outputs go besides its log: the gesture sink, the broker the robot's inputs
/// are published on, and the socket of the merge signal; the last two only in real time.
fn open_outputs(opt: &SimOptions) -> anyhow::Result<(Option<SimSink>, Option<SimBroker>, Option<std::net::UdpSocket>)> {
    if (opt.mqtt.is_some() || opt.merge_to.is_some()) && !opt.realtime {
        return Err(anyhow!(
            "simulate: --mqtt and --merge-to need --realtime (a live moderator runs on the wall clock)"
        ));
    }
    let sink = opt.gesture_sink.as_ref().map(SimSink::open).transpose()?;
    let broker = opt.mqtt.as_deref().map(SimBroker::open).transpose()?;
    let merge_out = match opt.merge_to {
        Some(_) => Some(std::net::UdpSocket::bind("127.0.0.1:0")?),
        None => None,
    };
    Ok((sink, broker, merge_out))
}

/// Where the car starts: on the road, before the robot, at `distance_m` straight-line from it
/// (to 0.1 m along the road).
fn start_along_m(road: &RoadLine, robot: (f64, f64), distance_m: f64) -> f64 {
    let robot_s = road.project(robot.0, robot.1).along_m;
    let off = |s: f64| (dist(road.point_at(s), robot) - distance_m).abs();
    (0..=(robot_s * 10.0) as i64).map(|i| i as f64 / 10.0).min_by(|a, b| off(*a).total_cmp(&off(*b))).unwrap_or(0.0)
}

/// The RSU's DENM (one event, repeated every `denm_interval_s`).
fn rsu_denm(s: &Scenario, frame: &LocalFrame, detection: TimestampIts) -> Denm {
    let (lat, lon) = frame.to_wgs84(s.rsu.position[0], s.rsu.position[1]);
    Denm {
        version: DenmVersion::V1,
        station_id: s.rsu.station_id,
        action_id: ActionId { originating_station_id: s.rsu.station_id, sequence_number: 1 },
        detection_time: detection,
        reference_time: detection,
        termination: None,
        event_position: GeoPosition::new(lat, lon),
        validity_duration_s: denm::DEFAULT_VALIDITY_S,
        transmission_interval_ms: Some((s.rsu.denm_interval_s * 1000.0) as u16),
        station_type: cam::station_type::ROAD_SIDE_UNIT,
        cause: Some((s.rsu.cause_code, 0)),
        information_quality: 3,
    }
}

/// The connected car's CAM at local position `car` (m), speed `v` and heading (deg).
fn car_cam(s: &Scenario, frame: &LocalFrame, car: (f64, f64), v: f64, heading_deg: f64, now: SystemTime) -> Cam {
    let (lat, lon) = frame.to_wgs84(car.0, car.1);
    Cam {
        station_id: s.car.station_id,
        station_type: cam::station_type::PASSENGER_CAR,
        generation_delta_time: TimestampIts::from_system_time(now).generation_delta_time(),
        position: GeoPosition::new(lat, lon),
        heading_deg: Some(heading_deg),
        heading_confidence_deg: Some(1.0),
        speed_mps: Some(v),
        speed_confidence_mps: Some(0.1),
        length_m: Some(4.5),
        width_m: Some(1.8),
        path_history: None,
    }
}

/// The pole's CPM: the car as its cameras see it, when within their range.
fn pole_cpm(s: &Scenario, frame: &LocalFrame, car: (f64, f64), v: f64, heading_deg: f64, now: SystemTime) -> Cpm {
    let pole = (s.pole.position[0], s.pole.position[1]);
    let mut objects = Vec::new();
    if dist(car, pole) <= s.pole.camera_range_m {
        let h = heading_deg.to_radians();
        objects.push(SeenObject {
            object_id: 17,
            x_m: car.0 - pole.0,
            y_m: car.1 - pole.1,
            position_confidence_m: 1.5,
            velocity_mps: Some((v * h.sin(), v * h.cos())),
            velocity_confidence_mps: 1.0,
            velocity_direction_confidence_deg: v2x::cpm::LANE_HEADING_CONFIDENCE_DEG,
            age_ms: 1000,
            class: ObjectClassKind::PASSENGER_CAR,
            class_confidence_pct: 85,
        });
    }
    let (lat, lon) = frame.to_wgs84(pole.0, pole.1);
    crate::pole::pole_cpm(s.pole.station_id, GeoPosition::new(lat, lon), now, &objects, &[])
}

fn write_log(lines: &[moderator::log::LogLine], path: &Path) -> anyhow::Result<()> {
    let mut w = moderator::log::LogWriter::create(&path.display().to_string(), path)?;
    for l in lines {
        w.write(l)?;
    }
    Ok(())
}
