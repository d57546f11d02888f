//! One closed-loop run: SUMO drives the traffic, the pole and the connected cars tell the
//! real decision core about it through the real encoders, and the robot's gesture is the
//! side road's signal.

use std::collections::{HashMap, HashSet};
use std::path::Path;
use std::process::{Child, Stdio};
use std::time::Duration;

use anyhow::{bail, Context};
use serde::Serialize;
use v2x::cam::{self, Cam};
use v2x::cpm::{self, CpmEncoding, ObjectClassKind};
use v2x::framing::{Framing, GnSource, MessageKind};
use v2x::{GeoPosition, TimestampIts};

use moderator::config::RobotConfig;
use moderator::decision::State;

use super::network::{attribute, Site, JUNCTION, SIDE_IN, SIDE_LENGTH_M};
use super::traci::{Traci, VehicleState};
use crate::campaign::{CampaignConfig, PoleSection};
use crate::harness::VirtualRobot;
use crate::pole::{pole_cpm, SeenObject};
use crate::rng::Rng;

/// SUMO's step and the robot's decision cycle (s).
pub const STEP_S: f64 = 0.1;

/// Main-road traffic runs this long before the side road's does and anything is measured:
/// the time a car at 0.8 × the site's limit needs from the network's end to the gate, so that
/// no side-road driver meets a road that is only filling up.
pub fn warm_up_s(site: &Site) -> f64 {
    (super::network::MAIN_HALF_LENGTH_M / (0.8 * site.speed_limit_mps)).ceil()
}
/// A side-road vehicle this close to the line asks to merge (the gate camera's region, m).
const REQUEST_ZONE_M: f64 = 15.0;
/// Passenger car length in the route file's vehicle type (m).
const CAR_LENGTH_M: f64 = 4.5;
/// The route file's vehicle type's acceleration (m/s²): no SUMO car speeds up harder.
const CAR_ACCEL_MPS2: f64 = 2.6;
/// The pole: this far up the road from the gate, 6 m off the road on the robot's side.
const POLE_ALONG_M: f64 = -20.0;
const POLE_STATION: u32 = 1001;
/// What the link between pole and robot does in every run: the chain bench's measured
/// capture → decision p50/p99 170/281 ms gives 0.3 s; one CPM in ten lost; one object in
/// twenty missed by the camera.
const CPM_LATENCY_S: f64 = 0.3;
const CPM_LOSS: f64 = 0.1;
const CAMERA_MISS: f64 = 0.05;
const CAM_HZ: f64 = 10.0;

/// How the gate is run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Gate {
    /// The robot's gesture: green on PASS (SAFE on a merge it was asked about), red otherwise;
    /// the driver obeys it and does not look again (so that what the robot decides is what
    /// is measured).
    Robot,
    /// No robot: the side road yields by its own sight (minor green, the wall's visibility).
    NoRobot,
    /// A fixed-time signal: the side road gets 12 s of green in every 60 s.
    Signal,
    /// A gate that always shows PASS and drivers who trust it blindly: not a baseline to
    /// beat but the proof that the measurement sees what an unsafe gate does (conflicts,
    /// collisions), as the chain bench reports a robot that never stops.
    NeverStop,
    /// The clairvoyant gate: it knows every main-road vehicle's true state and what SUMO lets
    /// it do (its own top speed on its lane, the type's acceleration), and shows PASS exactly
    /// when none can enter the manoeuvre's conflict area (the zone, in the directions the
    /// manoeuvre crosses) within the manoeuvre's clearing time: no walk, no gesture, no
    /// latency. The wait no perception or prediction can beat with that gap.
    Clairvoyant,
}

impl Gate {
    pub fn name(self) -> &'static str {
        match self {
            Gate::Robot => "robot",
            Gate::NoRobot => "baseline_no_robot",
            Gate::Signal => "baseline_signal",
            Gate::NeverStop => "never_stop",
            Gate::Clairvoyant => "baseline_clairvoyant",
        }
    }
}

/// One run's parameters.
#[derive(Debug, Clone, Serialize)]
pub struct RunSpec {
    pub gate: Gate,
    /// Main-road vehicles per hour in each direction.
    pub demand_veh_h: f64,
    pub side_veh_h: f64,
    pub connected_share: f64,
    /// Share of side-road drivers who ignore the robot and merge by their own sight (as
    /// without it); the others obey it.
    pub ignore_share: f64,
    pub seed: u64,
    pub duration_s: f64,
    /// Write the robot's decision log (`moderator.jsonl`, the live runner's format) into the
    /// run's folder.
    #[serde(skip)]
    pub log: bool,
    /// What the site has learned of its speeds, loaded into the robot at the start.
    #[serde(skip)]
    pub speed_cap: Option<moderator::speed_cap::SpeedCapState>,
}

/// What one run gave.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RunResult {
    pub merges: u32,
    /// SSM conflicts of merged side-road vehicles (TTC < 1.5 s or PET < 1.0 s); for the robot,
    /// of those that merged on PASS.
    pub conflicts: u32,
    pub collisions: u32,
    /// SUMO's waitingTime of every side-road vehicle (s; unfinished ones included).
    pub waits_s: Vec<f64>,
    pub stop_s: f64,
    pub request_s: f64,
    pub interventions: u32,
    pub false_stop_s: f64,
    pub duration_s: f64,
    /// Side-road vehicles the route file asks for in the measured time (its mean).
    pub side_demand: f64,
    /// Side-road vehicles that entered the side road (the demand that reached the gate).
    pub side_departed: u32,
    /// What the robot learned of the site's speeds in this run (the robot's run only).
    #[serde(skip)]
    pub speed_cap: Option<moderator::speed_cap::SpeedCapState>,
}

/// The main road's truth for scoring: each vehicle's zone intervals [enter, leave) (s).
#[derive(Default)]
struct Truth {
    open: HashMap<String, f64>,
    intervals: Vec<[f64; 2]>,
}

impl Truth {
    fn observe(&mut self, id: &str, inside: bool, t: f64) {
        match (inside, self.open.get(id).copied()) {
            (true, None) => {
                self.open.insert(id.to_string(), t);
            }
            (false, Some(a)) => {
                self.intervals.push([a, t]);
                self.open.remove(id);
            }
            _ => {}
        }
    }
}

fn free_port() -> anyhow::Result<u16> {
    Ok(std::net::TcpListener::bind(("127.0.0.1", 0))?.local_addr()?.port())
}

/// Writes the route file: Poisson flows on the main road (each direction) and the side road
/// (half turning each way), one passenger-car type with SUMO's defaults and a ±10 % spread
/// of desired speeds around the limit. The side road's flow begins after the warm-up, when the
/// main road is full, and both run to the end of the measured time.
fn write_routes(path: &Path, spec: &RunSpec, warm_up_s: f64) -> anyhow::Result<()> {
    let p = |veh_h: f64| (veh_h / 3600.0).min(1.0);
    let text = format!(
        r#"<routes>
  <vType id="car" vClass="passenger" length="{CAR_LENGTH_M}" accel="{CAR_ACCEL_MPS2}" decel="4.5" emergencyDecel="9.0" sigma="0.5" speedFactor="normc(1,0.1,0.7,1.3)"/>
  <route id="fw" edges="main_fw_in main_fw_out"/>
  <route id="bw" edges="main_bw_in main_bw_out"/>
  <route id="side_fw" edges="{SIDE_IN} main_fw_out"/>
  <route id="side_bw" edges="{SIDE_IN} main_bw_out"/>
  <flow id="fw" type="car" route="fw" begin="0" end="{d}" probability="{}" departSpeed="max" departLane="best"/>
  <flow id="bw" type="car" route="bw" begin="0" end="{d}" probability="{}" departSpeed="max" departLane="best"/>
  <flow id="sidefw" type="car" route="side_fw" begin="{w}" end="{d}" probability="{}" departSpeed="max"/>
  <flow id="sidebw" type="car" route="side_bw" begin="{w}" end="{d}" probability="{}" departSpeed="max"/>
</routes>
"#,
        p(spec.demand_veh_h),
        p(spec.demand_veh_h),
        p(spec.side_veh_h / 2.0),
        p(spec.side_veh_h / 2.0),
        w = warm_up_s,
        d = warm_up_s + spec.duration_s
    );
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

fn start_sumo(site: &Site, dir: &Path, spec: &RunSpec, port: u16) -> anyhow::Result<Child> {
    let routes = dir.join("routes.rou.xml");
    write_routes(&routes, spec, warm_up_s(site))?;
    let f = |n: &str| dir.join(n).display().to_string();
    super::network::sumo_command("sumo")
        .arg("-n")
        .arg(&site.net_file)
        .arg("-r")
        .arg(&routes)
        .args([
            "--step-length",
            &STEP_S.to_string(),
            "--begin",
            "0",
            "--end",
            &(warm_up_s(site) + spec.duration_s).to_string(),
            "--seed",
            &spec.seed.to_string(),
        ])
        .args(["--xml-validation", "never", "--xml-validation.net", "never", "--xml-validation.routes", "never"])
        .args([
            "--remote-port",
            &port.to_string(),
            "--no-step-log",
            "true",
            "--no-warnings",
            "true",
            "--time-to-teleport",
            "-1",
        ])
        .args([
            "--collision.action",
            "warn",
            "--collision.check-junctions",
            "true",
            "--collision-output",
            &f("collisions.xml"),
        ])
        .args(["--tripinfo-output", &f("tripinfo.xml"), "--tripinfo-output.write-unfinished", "true"])
        .args([
            "--device.ssm.probability",
            "1",
            "--device.ssm.measures",
            "TTC PET",
            "--device.ssm.thresholds",
            "3.0 2.0",
            "--device.ssm.range",
            "60",
            "--device.ssm.file",
            &f("ssm.xml"),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .context("starting sumo (Debian's `sumo` package; scripts/setup.sh installs it)")
}

fn is_side(id: &str) -> bool {
    id.starts_with("side")
}

/// Runs one closed loop in `dir` (SUMO's outputs are left there).
pub fn run(cfg: &RobotConfig, site: &Site, spec: &RunSpec, dir: &Path) -> anyhow::Result<RunResult> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let port = free_port()?;
    let mut sumo = start_sumo(site, dir, spec, port)?;
    let result = drive(cfg, site, spec, port, dir);
    if result.is_err() {
        let _ = sumo.kill();
    }
    let status = sumo.wait()?;
    let mut err = String::new();
    if let Some(mut e) = sumo.stderr.take() {
        use std::io::Read;
        let _ = e.read_to_string(&mut err);
    }
    let (mut result, merged_on_pass) =
        result.with_context(|| format!("in {} (SUMO said: {})", dir.display(), err.trim()))?;
    if !status.success() {
        bail!("sumo exited with {status} in {}: {err}", dir.display());
    }
    score_outputs(dir, &mut result, spec.gate, &merged_on_pass)?;
    result.side_demand = spec.side_veh_h * spec.duration_s / 3600.0;
    Ok(result)
}

struct Loop<'a> {
    site: &'a Site,
    frame: v2x::geo::LocalFrame,
    road: moderator::geo::RoadLine,
    pole: (f64, f64),
    pole_src: GnSource,
    params: PoleSection,
    noise: Rng,
    reports: HashMap<String, u32>,
    object_ids: HashMap<String, u16>,
    cpm_queue: std::collections::VecDeque<(f64, Vec<u8>)>,
    sensors: Vec<v2x::cpm::SensorDescription>,
}

impl Loop<'_> {
    /// A main-road vehicle's along-road front position and signed speed.
    fn along(&self, v: &VehicleState) -> (f64, f64) {
        let s = self.road.project(v.x_m, v.y_m).along_m;
        let forward = v.id.starts_with("fw");
        (s, if forward { v.speed_mps } else { -v.speed_mps })
    }

    fn error(&mut self, p95: f64) -> f64 {
        let sd = p95 / 1.96;
        if self.noise.chance(self.params.outlier_rate) {
            3.0 * sd * self.noise.normal()
        } else {
            sd * self.noise.normal()
        }
    }

    /// The pole's CPM about the main-road vehicles in its cameras' range, with the campaign's
    /// (the accuracy bench's measured) error model.
    fn cpm(&mut self, vehicles: &[VehicleState], now_sys: std::time::SystemTime) -> anyhow::Result<Vec<u8>> {
        let pole_s = self.site.gate_along_m + POLE_ALONG_M;
        let mut objects = Vec::new();
        for v in vehicles.iter().filter(|v| !is_side(&v.id)) {
            let (s, _) = self.along(v);
            let range = (s - pole_s).abs();
            if range > self.params.camera_range_m || self.noise.chance(CAMERA_MISS) {
                continue;
            }
            let next_id = self.object_ids.len() as u16 + 1;
            let object_id = *self.object_ids.entry(v.id.clone()).or_insert(next_id);
            let n = self.reports.entry(v.id.clone()).or_insert(0);
            *n += 1;
            let with_speed = *n > self.params.reports_without_speed;
            let p = self.params.clone();
            // The reference point is the vehicle's centre, half a length behind its front.
            let h = v.angle_deg.to_radians();
            let (de, dn) = (h.sin(), h.cos());
            let e_along = self.error((p.error_p95_pct / 100.0 * range).max(p.error_min_p95_m));
            let (cx, cy) =
                (v.x_m - de * CAR_LENGTH_M / 2.0 + de * e_along, v.y_m - dn * CAR_LENGTH_M / 2.0 + dn * e_along);
            let speed = (v.speed_mps + self.error(p.speed_error_p95_mps)).max(0.0);
            objects.push(SeenObject {
                object_id,
                x_m: cx - self.pole.0,
                y_m: cy - self.pole.1,
                position_confidence_m: (p.position_confidence_pct / 100.0 * range).max(p.min_position_confidence_m),
                velocity_mps: with_speed.then_some((speed * de, speed * dn)),
                velocity_confidence_mps: p.speed_confidence_mps,
                velocity_direction_confidence_deg: if speed > 3.0 {
                    v2x::cpm::LANE_HEADING_CONFIDENCE_DEG
                } else {
                    f64::NAN
                },
                age_ms: 0,
                class: ObjectClassKind::PASSENGER_CAR,
                class_confidence_pct: 80,
            });
        }
        let c = pole_cpm(self.pole_src.station_id, self.pole_src.position, now_sys, &objects, &self.sensors);
        Ok(cpm::encode_cpm(&c, CpmEncoding::Conformant)?)
    }

    fn cam(
        &self,
        v: &VehicleState,
        station_id: u32,
        now_sys: std::time::SystemTime,
    ) -> anyhow::Result<(Vec<u8>, GnSource)> {
        let (lat, lon) = self.frame.to_wgs84(v.x_m, v.y_m);
        let mut position = GeoPosition::new(lat, lon);
        (position.semi_major_m, position.semi_minor_m) = (1.0, 1.0);
        let c = Cam {
            station_id,
            station_type: cam::station_type::PASSENGER_CAR,
            generation_delta_time: TimestampIts::from_system_time(now_sys).generation_delta_time(),
            position,
            heading_deg: Some(v.angle_deg.rem_euclid(360.0)),
            heading_confidence_deg: Some(1.0),
            speed_mps: Some(v.speed_mps),
            speed_confidence_mps: Some(0.2),
            length_m: Some(CAR_LENGTH_M),
            width_m: Some(1.8),
            path_history: None,
        };
        Ok((cam::encode_cam(&c)?, GnSource::new(station_id, c.station_type, position)))
    }
}

/// A stable per-vehicle draw in [0, 1) from the run's seed and the vehicle's id.
fn draw(seed: u64, id: &str) -> f64 {
    let mut h = seed ^ 0x9E37_79B9_7F4A_7C15;
    for b in id.bytes() {
        h = (h ^ b as u64).wrapping_mul(0x0100_0000_01B3);
    }
    Rng::new(h).unit()
}

/// The side road's signal for `gate` at `t`: main links always green except in the fixed
/// signal's side phase.
/// `front_ignores`: the side-road vehicle at the head of the queue is one that ignores the
/// robot (the signal is the head vehicle's: the ones behind it wait behind it).
fn signal_state(site: &Site, gate: Gate, robot_stop: bool, front_ignores: bool, t: f64) -> String {
    let (main, side) = match gate {
        Gate::Robot if front_ignores => ('G', 'g'),
        Gate::Robot => ('G', if robot_stop { 'r' } else { 'G' }),
        Gate::Clairvoyant => ('G', if robot_stop { 'r' } else { 'G' }),
        Gate::NoRobot => ('G', 'g'),
        Gate::NeverStop => ('G', 'G'),
        Gate::Signal => {
            // 60 s: main 43 s green, 3 s yellow, 2 s all red; side 12 s green... the side's
            // yellow and all-red fall in the next cycle's first 5 s, during which the main
            // road still waits.
            let c = t.rem_euclid(60.0);
            if c < 5.0 {
                ('r', if c < 3.0 { 'y' } else { 'r' })
            } else if c < 43.0 {
                ('G', 'r')
            } else if c < 46.0 {
                ('y', 'r')
            } else if c < 48.0 {
                ('r', 'r')
            } else {
                ('r', 'G')
            }
        }
    };
    let mut s = vec!['r'; site.links];
    for &i in &site.main_links {
        s[i] = main;
    }
    for &i in &site.side_links {
        s[i] = side;
    }
    s.into_iter().collect()
}

/// The loop; returns the run's figures and the side-road vehicles that merged on PASS.
fn drive(
    cfg: &RobotConfig,
    site: &Site,
    spec: &RunSpec,
    port: u16,
    dir: &Path,
) -> anyhow::Result<(RunResult, HashSet<String>)> {
    let mut traci = Traci::connect(port, Duration::from_secs(30))?;
    traci.subscribe_vehicles_around(JUNCTION, 2.0 * super::network::MAIN_HALF_LENGTH_M)?;
    let frame = cfg.frame();
    let road = cfg.road().map_err(|e| anyhow::anyhow!("{e}"))?;
    let gate_s = site.gate_along_m;
    let (pe, pn) = {
        let (e, n) = road.point_at(gate_s + POLE_ALONG_M);
        let (je, jn) = road.point_at(gate_s);
        let d = je.hypot(jn).max(1e-9);
        (e - je / d * 6.0, n - jn / d * 6.0)
    };
    let (plat, plon) = frame.to_wgs84(pe, pn);
    // The road's direction at the pole, counter-clockwise from East.
    let road_deg = {
        let (e0, n0) = road.point_at(gate_s + POLE_ALONG_M - 1.0);
        let (e1, n1) = road.point_at(gate_s + POLE_ALONG_M + 1.0);
        (n1 - n0).atan2(e1 - e0).to_degrees()
    };
    let mut lp = Loop {
        site,
        frame,
        road,
        pole: (pe, pn),
        pole_src: GnSource::new(POLE_STATION, cam::station_type::ROAD_SIDE_UNIT, GeoPosition::new(plat, plon)),
        params: CampaignConfig::default().pole,
        noise: Rng::new(spec.seed.wrapping_mul(0x2545_F491_4F6C_DD1D)),
        reports: HashMap::new(),
        object_ids: HashMap::new(),
        cpm_queue: Default::default(),
        sensors: crate::pole::pole_sensors_along(CampaignConfig::default().pole.camera_range_m, road_deg),
    };
    let mut bot = VirtualRobot::new(cfg, Framing::Uper)?;
    if let Some(state) = &spec.speed_cap {
        bot.load_speed_cap(state.clone());
    }
    let mut log = match (spec.log && spec.gate == Gate::Robot).then(|| dir.join("moderator.jsonl")) {
        Some(p) => Some(moderator::log::LogWriter::create(&p.display().to_string(), &p)?),
        None => None,
    };
    let zod_half = cfg.map.zod_length_m / 2.0;
    let (zod_a, zod_b) = (gate_s - zod_half, gate_s + zod_half);
    let manoeuvres = cfg.manoeuvres().map_err(|e| anyhow::anyhow!("{e}"))?;
    // A side-road route joins the main road in one direction: into the near lane (its
    // traffic's direction) it is the turn that crosses nothing else.
    let manoeuvre_of = |id: &str| {
        let joins = if id.starts_with("sidefw") { 1.0 } else { -1.0 };
        let into_near = joins == manoeuvres.near_lane_direction();
        use moderator::manoeuvre::{DrivingSide, Manoeuvre};
        match (manoeuvres.section().driving_side, into_near) {
            (DrivingSide::Right, true) | (DrivingSide::Left, false) => Manoeuvre::RightTurn,
            _ => Manoeuvre::LeftTurn,
        }
    };
    let mut last_area = manoeuvres.area(None);
    let mut truth = Truth::default();
    let mut truth_fw = Truth::default();
    let mut cycles: Vec<(f64, bool, bool, moderator::manoeuvre::ConflictArea)> = Vec::new();
    let mut r = RunResult { duration_s: spec.duration_s, ..Default::default() };
    let mut on_side: HashSet<String> = HashSet::new();
    let mut merged_ids: HashSet<String> = HashSet::new();
    let mut merged_on_pass: HashSet<String> = HashSet::new();
    let mut vehicles = Vec::new();
    let mut stop = false;
    let mut stop_before = false;
    let mut next_cpm = 0.0;
    let mut next_cam: HashMap<String, f64> = HashMap::new();
    let ignores = |id: &str| draw(spec.seed ^ 2, id) < spec.ignore_share;
    let mut front_ignores = false;
    let steps = ((warm_up_s(site) + spec.duration_s) / STEP_S).round() as u64;
    for k in 1..=steps {
        let t = k as f64 * STEP_S;
        let state = signal_state(site, spec.gate, stop, front_ignores, t);
        traci.step(t, Some((JUNCTION, &state)), &mut vehicles)?;
        let (_, now_sys) = bot.clock(t);
        // Truth: the body of every main-road vehicle against the zone.
        for v in vehicles.iter().filter(|v| !is_side(&v.id)) {
            let (s, vs) = lp.along(v);
            let rear = s - vs.signum() * CAR_LENGTH_M;
            let inside = s.max(rear) >= zod_a && s.min(rear) <= zod_b;
            // Each direction's traffic apart: a manoeuvre crosses one or both.
            if v.id.starts_with("fw") { &mut truth_fw } else { &mut truth }.observe(&v.id, inside, t);
        }
        let present: HashSet<&str> = vehicles.iter().map(|v| v.id.as_str()).collect();
        for tr in [&mut truth, &mut truth_fw] {
            for id in tr.open.keys().filter(|id| !present.contains(id.as_str())).cloned().collect::<Vec<_>>() {
                tr.observe(&id, false, t);
            }
        }
        // Side road: a vehicle that left the side road merged, on the gesture shown then.
        let mut requesting = false;
        for v in vehicles.iter().filter(|v| is_side(&v.id)) {
            if v.road == SIDE_IN {
                if on_side.insert(v.id.clone()) && !merged_ids.contains(&v.id) {
                    r.side_departed += 1;
                }
                requesting |= v.lane_pos_m >= SIDE_LENGTH_M - REQUEST_ZONE_M - 1.0;
            } else if on_side.remove(&v.id) {
                merged_ids.insert(v.id.clone());
                r.merges += 1;
                if spec.gate == Gate::Robot && !stop && !ignores(&v.id) {
                    merged_on_pass.insert(v.id.clone());
                }
            }
        }
        // Connected cars' CAMs (20 ms on the air: delivered at this step).
        for v in vehicles.iter().filter(|v| !is_side(&v.id) && draw(spec.seed, &v.id) < spec.connected_share) {
            let due = next_cam.entry(v.id.clone()).or_insert(t);
            if t + 1e-9 >= *due {
                *due += 1.0 / CAM_HZ;
                let station = 30_000 + (draw(spec.seed ^ 1, &v.id) * 1e6) as u32;
                let (bytes, src) = lp.cam(v, station, now_sys)?;
                bot.deliver(t, MessageKind::Cam, &bytes, &src)?;
            }
        }
        // The pole's CPM at 5 Hz, through the link's latency and loss.
        if t + 1e-9 >= next_cpm {
            next_cpm += 1.0 / lp.params.cpm_hz;
            let bytes = lp.cpm(&vehicles, now_sys)?;
            if !lp.noise.chance(CPM_LOSS) {
                lp.cpm_queue.push_back((t + CPM_LATENCY_S, bytes));
            }
        }
        while lp.cpm_queue.front().is_some_and(|(due, _)| *due <= t + 1e-9) {
            let (_, b) = lp.cpm_queue.pop_front().expect("checked");
            let src = lp.pole_src;
            bot.deliver(t, MessageKind::Cpm, &b, &src)?;
        }
        let head = vehicles.iter().filter(|v| v.road == SIDE_IN).max_by(|a, b| a.lane_pos_m.total_cmp(&b.lane_pos_m));
        front_ignores = head.is_some_and(|v| ignores(&v.id));
        // The head vehicle's manoeuvre: the robot is told it (the driver indicates, the
        // robot's camera or ROS reads it).
        let head_manoeuvre = head.map(|v| manoeuvre_of(&v.id));
        if requesting {
            bot.merge_signal_for(t, head_manoeuvre);
            last_area = manoeuvres.area(head_manoeuvre);
        }
        let c = bot.cycle(t);
        // PASS is the robot SAFE on a merge it was asked about; anything else (STOP, or no
        // gesture because nobody has asked yet) holds the side road at the line: a driver
        // behind the wall goes only on the robot's word.
        stop = !(c.line.merge && c.outcome.state == State::Safe);
        if spec.gate == Gate::Clairvoyant {
            stop = !(requesting
                && head_manoeuvre
                    .is_some_and(|m| clairvoyant_pass(&lp, &vehicles, &manoeuvres.area(Some(m)), zod_a, zod_b)));
        }
        if let Some(w) = log.as_mut() {
            w.write(&c.line).context("writing the robot's log")?;
        }
        bot.end_cycle();
        let shown_stop = match spec.gate {
            Gate::Robot | Gate::Clairvoyant => stop,
            Gate::NoRobot | Gate::NeverStop => false,
            Gate::Signal => state.chars().nth(site.side_links[0]) != Some('G'),
        };
        if requesting {
            r.request_s += STEP_S;
            if shown_stop {
                r.stop_s += STEP_S;
                if !stop_before {
                    r.interventions += 1;
                }
            }
        }
        stop_before = shown_stop && requesting;
        cycles.push((t, shown_stop, requesting, last_area));
    }
    traci.close()?;
    if spec.gate == Gate::Robot {
        r.speed_cap = Some(bot.moderation().speed_cap_state().clone());
    }
    for tr in [&mut truth, &mut truth_fw] {
        for id in tr.open.keys().cloned().collect::<Vec<_>>() {
            tr.observe(&id, false, f64::INFINITY);
        }
    }
    // False STOP as the campaign counts it: STOP (while a merge is asked for) with no true
    // road user in the manoeuvre's directions inside or entering within its clearing time
    // + 2 s.
    r.false_stop_s = cycles
        .iter()
        .filter(|(t, s, req, area)| {
            let within = |tr: &Truth| crate::campaign::threat(&tr.intervals, *t, area.clearing_s + 2.0);
            let danger =
                (area.directions.increasing && within(&truth_fw)) || (area.directions.decreasing && within(&truth));
            *s && *req && !danger
        })
        .count() as f64
        * STEP_S;
    Ok((r, merged_on_pass))
}

/// The clairvoyant gate's PASS: no main-road vehicle in the area's directions is inside the
/// zone [zod_a, zod_b] (its body) or can reach it within the clearing time, speeding up at
/// the vehicle type's acceleration up to its own top speed on its lane — which SUMO's
/// vehicles never exceed, so it is the earliest they can come.
fn clairvoyant_pass(
    lp: &Loop<'_>,
    vehicles: &[VehicleState],
    area: &moderator::manoeuvre::ConflictArea,
    zod_a: f64,
    zod_b: f64,
) -> bool {
    !vehicles.iter().filter(|v| !is_side(&v.id) && v.road != SIDE_IN).any(|v| {
        let (s, vs) = lp.along(v);
        let dir = if v.id.starts_with("fw") { 1.0 } else { -1.0 };
        if !area.directions.includes(Some(dir)) {
            return false;
        }
        let rear = s - dir * CAR_LENGTH_M;
        if s.max(rear) >= zod_a && s.min(rear) <= zod_b {
            return true;
        }
        // The front's distance to the zone's near edge; negative = past it, leaving.
        let gap = if dir > 0.0 { zod_a - s } else { s - zod_b };
        if gap < 0.0 {
            return false;
        }
        let (v0, top) = (vs.abs(), v.allowed_speed_mps.max(vs.abs()));
        let t_top = (top - v0) / CAR_ACCEL_MPS2;
        let d_top = v0 * t_top + 0.5 * CAR_ACCEL_MPS2 * t_top * t_top;
        let t = if gap <= d_top {
            (-v0 + (v0 * v0 + 2.0 * CAR_ACCEL_MPS2 * gap).sqrt()) / CAR_ACCEL_MPS2
        } else {
            t_top + (gap - d_top) / top.max(1e-9)
        };
        t <= area.clearing_s
    })
}

/// Reads SUMO's outputs of the run in `dir`: waiting times, collisions, SSM conflicts.
fn score_outputs(dir: &Path, r: &mut RunResult, gate: Gate, merged_on_pass: &HashSet<String>) -> anyhow::Result<()> {
    let read =
        |n: &str| std::fs::read_to_string(dir.join(n)).with_context(|| format!("reading {}", dir.join(n).display()));
    for line in read("tripinfo.xml")?.lines().filter(|l| l.trim_start().starts_with("<tripinfo ")) {
        if attribute(line, "id").is_some_and(is_side) {
            let w: f64 = attribute(line, "waitingTime")
                .and_then(|v| v.parse().ok())
                .with_context(|| format!("tripinfo without waitingTime: {line}"))?;
            r.waits_s.push(w);
        }
    }
    r.collisions = read("collisions.xml")?.lines().filter(|l| l.trim_start().starts_with("<collision ")).count() as u32;
    // One conflict per (side-road vehicle, main-road vehicle) pair: SSM logs each from both
    // sides, and a side-road queue's own follower conflicts are no merge conflicts.
    let mut pairs: HashSet<(String, String)> = HashSet::new();
    let (mut ego, mut foe, mut worst) = (String::new(), String::new(), false);
    for line in read("ssm.xml")?.lines().map(str::trim_start) {
        if line.starts_with("<conflict ") {
            ego = attribute(line, "ego").unwrap_or_default().to_string();
            foe = attribute(line, "foe").unwrap_or_default().to_string();
            worst = false;
        } else if line.starts_with("<minTTC ") || line.starts_with("<PET ") {
            let limit = if line.starts_with("<minTTC ") { 1.5 } else { 1.0 };
            if attribute(line, "value").and_then(|v| v.parse::<f64>().ok()).is_some_and(|v| v < limit) {
                worst = true;
            }
        } else if line.starts_with("</conflict>") && worst {
            // The robot answers for the merges it let through; a baseline for every merge.
            let counts = |id: &str| is_side(id) && (gate != Gate::Robot || merged_on_pass.contains(id));
            let pair = match (is_side(&ego), is_side(&foe)) {
                (true, false) => Some((ego.clone(), foe.clone())),
                (false, true) => Some((foe.clone(), ego.clone())),
                _ => None,
            };
            if let Some(p) = pair.filter(|p| counts(&p.0)) {
                pairs.insert(p);
            }
        }
    }
    let conflicts = pairs.len() as u32;
    r.conflicts = conflicts;
    Ok(())
}
