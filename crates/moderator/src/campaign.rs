//! `moderator campaign`: a Monte-Carlo safety campaign. N randomized scenarios of the merge run
//! in virtual time through the real decision cycle ([`crate::harness`]; every CAM and CPM
//! through the real encoder and decoder) and are scored against the simulated ground truth.
//!
//! The world of one scenario: a straight main road 8 m north of the robot, a 50 m Zone of
//! Danger centred on the robot's projection, the pole 20 m west of the robot with a camera each
//! way, 1–6 road users (cars, trucks, motorcycles, cyclists) from either side at 2–30 m/s —
//! cruising, braking to a stop inside the zone, or accelerating — connected (CAMs at 1–10 Hz)
//! or not, message loss, CPM latency, camera misses, a perception error model, the pole going
//! silent, and merge requests at random times.
//!
//! The perception error model is the stated-confidence contract: each CPM object's position
//! and speed errors lie inside the 95 % interval the CPM states (uniform within it), except
//! for outliers (rate configurable) that lie 1.2–3× outside. Positions and speeds are the
//! object's reference point; road users are points along the road.
//!
//! Metrics (per merge request, after the robot's first decision cycle on it):
//! - **unsafe PASS**: the robot is not showing STOP while a true road user is inside the zone
//!   or enters it within `tau_cross_s`;
//! - **warning margin**: for each true entry during a merge request, entry time − start of the
//!   STOP that covers it;
//! - **false STOP share**: STOP time during which no true road user is inside or enters within
//!   τ_th + `false_stop_margin_s`, over all STOP time;
//! - **availability**: the truly safe merge-request time shown as PASS, over all of it.
//!
//! A scenario is *within its stated confidence and the stale limit* unless one of these holds
//! (each named in its result): a CPM object outside its stated interval (outlier); CPM latency
//! beyond `decision.stale_after_s`; the pole going silent; a road user whose freshest
//! measurement at the robot grew older than `fusion.max_age_s` (latency + loss + misses) while
//! it was within reach of the zone; or a road user
//! nothing could perceive `tau_cross_s` before it entered the zone (outside the camera range
//! and not connected).

use std::collections::VecDeque;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, Context};
use serde::{Deserialize, Serialize};
use v2x::cam::{self, Cam};
use v2x::cpm::{self, Cpm, CpmEncoding, ObjectClassKind, PerceivedObjectReport};
use v2x::framing::{Framing, GnSource, MessageKind};
use v2x::geo::LocalFrame;
use v2x::{GeoPosition, TimestampIts};

use crate::config::RobotConfig;
use crate::decision::State;
use crate::harness::VirtualRobot;

/// The robot's standby position for every scenario (any site would do).
const ORIGIN: (f64, f64) = (52.2670, 10.5210);
/// The main road runs east–west this far north of the robot.
const ROAD_NORTH_M: f64 = 8.0;
/// Users beyond this distance from the robot have left the scene.
const SCENE_HALF_LENGTH_M: f64 = 400.0;
/// Simulation step.
const STEP_S: f64 = 0.01;
/// CAMs reach the robot this long after generation.
const CAM_LATENCY_S: f64 = 0.02;

// ---------------------------------------------------------------- config

/// `configs/campaign.toml`: the scenario distribution. Ranges are `[min, max]`, sampled
/// uniformly.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct CampaignConfig {
    pub scenario: ScenarioSection,
    pub traffic: TrafficSection,
    pub v2x: V2xSection,
    pub pole: PoleSection,
    pub merge: MergeSection,
    /// Overrides of the robot config's `[decision]` and `[fusion]` keys, TOML as in robot.toml.
    pub moderator: ModeratorSection,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScenarioSection {
    pub duration_s: f64,
    /// How long a merging road user needs to cross: the horizon of an unsafe PASS (seed paper
    /// τ_th).
    pub tau_cross_s: f64,
    /// STOP counts as false when no true user enters within τ_th + this.
    pub false_stop_margin_s: f64,
    pub zod_length_m: f64,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrafficSection {
    pub road_users: [u32; 2],
    pub speed_mps: [f64; 2],
    pub cyclist_speed_mps: [f64; 2],
    /// Relative frequencies of car, truck, motorcycle, cyclist.
    pub kind_weights: [f64; 4],
    /// Where users are when they appear: distance from the robot along the road, and when.
    pub start_distance_m: [f64; 2],
    pub start_time_s: [f64; 2],
    pub p_brake_to_stop_in_zone: f64,
    pub p_accelerate: f64,
    pub accel_mps2: [f64; 2],
    /// The most a cyclist accelerates.
    pub cyclist_accel_mps2: f64,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct V2xSection {
    /// Share of connected road users (per scenario, sampled from this range).
    pub penetration: [f64; 2],
    pub cam_hz: [f64; 2],
    pub loss: [f64; 2],
    pub position_confidence_m: f64,
    pub speed_confidence_mps: f64,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct PoleSection {
    /// Along-road position of the pole relative to the robot (m); it stands 6 m beyond the road.
    pub position_m: f64,
    pub camera_range_m: f64,
    pub cpm_hz: f64,
    pub latency_s: [f64; 2],
    pub loss: [f64; 2],
    /// Probability that a CPM leaves out an object in range (camera miss).
    pub miss: [f64; 2],
    /// Stated 95 % position confidence: this share of the distance from the pole, at least
    /// `min_position_confidence_m` (a monocular camera's error grows with range).
    pub position_confidence_pct: f64,
    pub min_position_confidence_m: f64,
    pub speed_confidence_mps: f64,
    /// CPM objects outside their stated interval, per report.
    pub outlier_rate: f64,
    /// A new track's first reports carry no velocity (not converged yet).
    pub reports_without_speed: u32,
    /// Probability that the pole goes silent mid-run.
    pub p_silent: f64,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct MergeSection {
    pub requests: [u32; 2],
    pub duration_s: [f64; 2],
}

#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModeratorSection {
    pub decision: Option<toml::Table>,
    pub fusion: Option<toml::Table>,
}

impl Default for CampaignConfig {
    fn default() -> Self {
        Self {
            scenario: ScenarioSection { duration_s: 20.0, tau_cross_s: 5.0, false_stop_margin_s: 2.0, zod_length_m: 50.0 },
            traffic: TrafficSection {
                road_users: [1, 6],
                speed_mps: [2.0, 30.0],
                cyclist_speed_mps: [2.0, 8.0],
                kind_weights: [0.6, 0.15, 0.1, 0.15],
                start_distance_m: [60.0, 260.0],
                start_time_s: [0.0, 10.0],
                p_brake_to_stop_in_zone: 0.15,
                p_accelerate: 0.2,
                accel_mps2: [0.5, 3.0],
                cyclist_accel_mps2: 1.0,
            },
            v2x: V2xSection { penetration: [0.0, 1.0], cam_hz: [1.0, 10.0], loss: [0.0, 0.5], position_confidence_m: 1.0, speed_confidence_mps: 0.2 },
            pole: PoleSection {
                position_m: -20.0,
                camera_range_m: 220.0,
                cpm_hz: 5.0,
                latency_s: [0.1, 1.5],
                loss: [0.0, 0.5],
                miss: [0.0, 0.3],
                position_confidence_pct: 5.0,
                min_position_confidence_m: 0.5,
                speed_confidence_mps: 1.5,
                outlier_rate: 0.001,
                reports_without_speed: 2,
                p_silent: 0.1,
            },
            merge: MergeSection { requests: [1, 3], duration_s: [2.0, 8.0] },
            moderator: ModeratorSection::default(),
        }
    }
}

impl Default for ScenarioSection {
    fn default() -> Self {
        CampaignConfig::default().scenario
    }
}
impl Default for TrafficSection {
    fn default() -> Self {
        CampaignConfig::default().traffic
    }
}
impl Default for V2xSection {
    fn default() -> Self {
        CampaignConfig::default().v2x
    }
}
impl Default for PoleSection {
    fn default() -> Self {
        CampaignConfig::default().pole
    }
}
impl Default for MergeSection {
    fn default() -> Self {
        CampaignConfig::default().merge
    }
}

impl CampaignConfig {
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("campaign config {}", path.display()))?;
        let c: Self = toml::from_str(&text).map_err(|e| anyhow!("campaign config {}: {e}", path.display()))?;
        c.validate().map_err(|e| anyhow!("campaign config {}: {e}", path.display()))?;
        Ok(c)
    }

    fn validate(&self) -> Result<(), String> {
        let range = |k: &str, r: [f64; 2], lo: f64, hi: f64| {
            if r[0].is_finite() && r[1].is_finite() && lo <= r[0] && r[0] <= r[1] && r[1] <= hi {
                Ok(())
            } else {
                Err(format!("key `{k}` = {r:?}: needs {lo} <= min <= max <= {hi}"))
            }
        };
        let t = &self.traffic;
        range("traffic.speed_mps", t.speed_mps, 0.5, 70.0)?;
        range("traffic.cyclist_speed_mps", t.cyclist_speed_mps, 0.5, 70.0)?;
        range("traffic.start_distance_m", t.start_distance_m, 26.0, SCENE_HALF_LENGTH_M)?;
        range("traffic.start_time_s", t.start_time_s, 0.0, self.scenario.duration_s)?;
        range("traffic.accel_mps2", t.accel_mps2, 0.0, 10.0)?;
        range("v2x.penetration", self.v2x.penetration, 0.0, 1.0)?;
        range("v2x.cam_hz", self.v2x.cam_hz, 0.1, 10.0)?;
        range("v2x.loss", self.v2x.loss, 0.0, 0.99)?;
        range("pole.latency_s", self.pole.latency_s, 0.0, 10.0)?;
        range("pole.loss", self.pole.loss, 0.0, 0.99)?;
        range("pole.miss", self.pole.miss, 0.0, 0.99)?;
        if !(t.road_users[0] >= 1 && t.road_users[0] <= t.road_users[1] && t.road_users[1] <= 20) {
            return Err(format!("key `traffic.road_users` = {:?}: needs 1 <= min <= max <= 20", t.road_users));
        }
        if !(self.merge.requests[0] <= self.merge.requests[1] && self.merge.requests[1] <= 10) {
            return Err(format!("key `merge.requests` = {:?}: needs min <= max <= 10", self.merge.requests));
        }
        range("merge.duration_s", self.merge.duration_s, 0.1, self.scenario.duration_s)?;
        if !(self.scenario.duration_s > 1.0 && self.scenario.tau_cross_s > 0.0 && self.pole.cpm_hz > 0.0 && self.pole.cpm_hz <= 10.0) {
            return Err("keys `scenario.duration_s` > 1, `scenario.tau_cross_s` > 0, `pole.cpm_hz` in (0, 10] needed".into());
        }
        if t.kind_weights.iter().any(|w| !(*w >= 0.0)) || t.kind_weights.iter().sum::<f64>() <= 0.0 {
            return Err(format!("key `traffic.kind_weights` = {:?}: needs non-negative weights, not all 0", t.kind_weights));
        }
        Ok(())
    }

    /// The robot's config: the campaign's map plus the `[moderator]` overrides.
    pub fn robot_config(&self) -> anyhow::Result<RobotConfig> {
        let frame = LocalFrame::new(ORIGIN.0, ORIGIN.1);
        let (w, e) = (frame.to_wgs84(-SCENE_HALF_LENGTH_M - 100.0, ROAD_NORTH_M), frame.to_wgs84(SCENE_HALF_LENGTH_M + 100.0, ROAD_NORTH_M));
        let mut text = format!(
            "station_id = 4242\n[obu]\nlisten = \"udp://127.0.0.1:9\"\nsend = \"udp://127.0.0.1:9\"\n[map]\nrobot = [{}, {}]\nroad = [[{:.9}, {:.9}], [{:.9}, {:.9}]]\nzod_length_m = {}\n[cam]\nenabled = false\n[repeater]\nenabled = false\n",
            ORIGIN.0, ORIGIN.1, w.0, w.1, e.0, e.1, self.scenario.zod_length_m
        );
        for (name, table) in [("decision", &self.moderator.decision), ("fusion", &self.moderator.fusion)] {
            if let Some(t) = table {
                text.push_str(&format!("[{name}]\n{}\n", toml::to_string(t)?));
            }
        }
        Ok(RobotConfig::from_toml(&text, Path::new("campaign [moderator]"))?)
    }
}

// ---------------------------------------------------------------- scenarios

/// A deterministic PRNG (SplitMix64): scenario `i` of seed `s` is the same on every machine.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    pub fn range(&mut self, r: [f64; 2]) -> f64 {
        r[0] + (r[1] - r[0]) * self.unit()
    }
    pub fn int(&mut self, r: [u32; 2]) -> u32 {
        r[0] + (self.next_u64() % (r[1] - r[0] + 1) as u64) as u32
    }
    pub fn chance(&mut self, p: f64) -> bool {
        self.unit() < p
    }
    /// Uniform in [-1, 1].
    pub fn signed(&mut self) -> f64 {
        2.0 * self.unit() - 1.0
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Kind {
    Car,
    Truck,
    Motorcycle,
    Cyclist,
}

impl Kind {
    fn class(self) -> ObjectClassKind {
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
    BrakeToStop { brake_at_s: f64, decel_mps2: f64 },
    /// Accelerates from `from_s` (after it appeared) to its top speed.
    Accelerate { accel_mps2: f64, top_speed_mps: f64, from_s: f64 },
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RoadUser {
    pub id: u16,
    pub kind: Kind,
    /// +1 drives east (towards growing x), −1 west.
    pub direction: f64,
    /// Along-road position relative to the robot when it appears, and when (s).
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
    /// True along-road position and signed speed at `t`, or `None` before it appears or after
    /// it left the scene.
    pub fn state(&self, t: f64) -> Option<(f64, f64)> {
        let tau = t - self.appears_s;
        if tau < 0.0 {
            return None;
        }
        let v0 = self.speed_mps;
        let (d, v) = match self.motion {
            Motion::Cruise => (v0 * tau, v0),
            Motion::Accelerate { accel_mps2: a, top_speed_mps: top, from_s } => {
                let t_top = ((top - v0) / a).max(0.0);
                let ta = tau - from_s;
                if ta <= 0.0 {
                    (v0 * tau, v0)
                } else if ta <= t_top {
                    (v0 * tau + 0.5 * a * ta * ta, v0 + a * ta)
                } else {
                    (v0 * tau + 0.5 * a * t_top * t_top + (top - v0) * (ta - t_top), top)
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
        };
        let x = self.x0_m + self.direction * d;
        (x.abs() <= SCENE_HALF_LENGTH_M).then_some((x, self.direction * v))
    }
}

/// One randomized scenario, complete: a replayable file is this as JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scenario {
    pub index: u64,
    pub seed: u64,
    pub users: Vec<RoadUser>,
    /// Merge requests [start, end] (s).
    pub merges: Vec<[f64; 2]>,
    pub penetration: f64,
    pub cam_loss: f64,
    pub cpm_loss: f64,
    pub cpm_latency_s: f64,
    pub camera_miss: f64,
    pub pole_silent_at_s: Option<f64>,
    /// Per-report outlier draws use this seed; `outliers` says whether any happened.
    pub noise_seed: u64,
}

impl Scenario {
    /// Scenario `index` of campaign seed `seed`.
    pub fn sample(cfg: &CampaignConfig, seed: u64, index: u64) -> Self {
        let mut r = Rng::new(seed ^ index.wrapping_mul(0xD6E8_FEB8_6659_FD93));
        let t = &cfg.traffic;
        let zod_half = cfg.scenario.zod_length_m / 2.0;
        let penetration = r.range(cfg.v2x.penetration);
        let cam_hz = r.range(cfg.v2x.cam_hz);
        let n = r.int(t.road_users);
        let mut users = Vec::new();
        for id in 1..=n as u16 {
            let w = t.kind_weights;
            let pick = r.unit() * w.iter().sum::<f64>();
            let kind = if pick < w[0] {
                Kind::Car
            } else if pick < w[0] + w[1] {
                Kind::Truck
            } else if pick < w[0] + w[1] + w[2] {
                Kind::Motorcycle
            } else {
                Kind::Cyclist
            };
            let speed = r.range(if kind == Kind::Cyclist { t.cyclist_speed_mps } else { t.speed_mps });
            let direction = if r.chance(0.5) { 1.0 } else { -1.0 };
            // Where and when it is seen to be: `distance` from the robot at `at_s`. It has been
            // driving since it entered the scene at its far end (possibly before t = 0), so no
            // road user appears out of nowhere next to the zone.
            let distance = r.range(t.start_distance_m);
            let at_s = r.range(t.start_time_s);
            let x0 = -direction * SCENE_HALF_LENGTH_M;
            let appears_s = at_s - (SCENE_HALF_LENGTH_M - distance) / speed;
            let motion = if r.chance(t.p_brake_to_stop_in_zone) {
                // Stops somewhere inside the zone: braking distance v²/2b before the stop.
                let decel = r.range([2.0, 6.0]);
                let stop_x = r.range([-zod_half, zod_half]);
                let brake_from = (stop_x - x0).abs() - speed * speed / (2.0 * decel);
                if brake_from > 0.0 {
                    Motion::BrakeToStop { brake_at_s: brake_from / speed, decel_mps2: decel }
                } else {
                    Motion::Cruise
                }
            } else if r.chance(t.p_accelerate) {
                // Cruises to `distance`, then accelerates (from the moment it is seen); a
                // cyclist within its own abilities.
                let (accel, top) = if kind == Kind::Cyclist {
                    (r.range([t.accel_mps2[0].min(t.cyclist_accel_mps2), t.cyclist_accel_mps2]), t.cyclist_speed_mps[1])
                } else {
                    (r.range(t.accel_mps2), t.speed_mps[1])
                };
                Motion::Accelerate { accel_mps2: accel, top_speed_mps: top.max(speed), from_s: at_s - appears_s }
            } else {
                Motion::Cruise
            };
            let connected = kind != Kind::Cyclist && r.chance(penetration);
            users.push(RoadUser {
                id,
                kind,
                direction,
                x0_m: x0,
                appears_s,
                speed_mps: speed,
                motion,
                cam_hz: connected.then_some(cam_hz),
                cam_phase_s: r.unit(),
            });
        }
        let mut merges = Vec::new();
        let d = cfg.scenario.duration_s;
        for _ in 0..r.int(cfg.merge.requests) {
            let len = r.range(cfg.merge.duration_s);
            let start = r.range([1.0, (d - len).max(1.0)]);
            merges.push([start, (start + len).min(d)]);
        }
        merges.sort_by(|a, b| a[0].total_cmp(&b[0]));
        Self {
            index,
            seed,
            users,
            merges,
            penetration,
            cam_loss: r.range(cfg.v2x.loss),
            cpm_loss: r.range(cfg.pole.loss),
            cpm_latency_s: r.range(cfg.pole.latency_s),
            camera_miss: r.range(cfg.pole.miss),
            pole_silent_at_s: r.chance(cfg.pole.p_silent).then(|| r.range([d * 0.25, d * 0.75])),
            noise_seed: r.next_u64(),
        }
    }

    fn merge_active(&self, t: f64) -> Option<f64> {
        self.merges.iter().find(|m| m[0] <= t && t <= m[1]).map(|m| m[0])
    }
}

// ---------------------------------------------------------------- one run

/// What one scenario gave.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ScenarioResult {
    pub index: u64,
    pub unsafe_pass_s: f64,
    /// Why the scenario lies beyond its stated confidence / the stale limit (empty = within).
    pub beyond: Vec<String>,
    pub warning_margins_s: Vec<f64>,
    pub stop_s: f64,
    pub false_stop_s: f64,
    pub safe_request_s: f64,
    pub pass_on_safe_request_s: f64,
    pub request_s: f64,
    pub stop_during_request_s: f64,
    pub cpm_latency_s: f64,
    pub cpm_loss: f64,
    pub penetration: f64,
}

/// A user's zone intervals [enter, leave] (s), from the truth sampled at the step.
fn zone_intervals(u: &RoadUser, zod_half: f64, until_s: f64) -> Vec<[f64; 2]> {
    let mut out = Vec::new();
    let mut open: Option<f64> = None;
    let steps = (until_s / STEP_S).ceil() as u64;
    for i in 0..=steps {
        let t = i as f64 * STEP_S;
        let inside = u.state(t).is_some_and(|(x, _)| x.abs() <= zod_half);
        match (inside, open) {
            (true, None) => open = Some(t),
            (false, Some(a)) => {
                out.push([a, t]);
                open = None;
            }
            _ => {}
        }
    }
    if let Some(a) = open {
        out.push([a, f64::INFINITY]);
    }
    out
}

/// Whether a true road user is inside at `t` or enters within `horizon` (s).
fn threat(intervals: &[Vec<[f64; 2]>], t: f64, horizon: f64) -> bool {
    intervals.iter().flatten().any(|iv| iv[0] <= t + horizon && iv[1] >= t)
}

struct World<'a> {
    s: &'a Scenario,
    cfg: &'a CampaignConfig,
    frame: LocalFrame,
    pole_src: GnSource,
    noise: Rng,
    cpm_queue: VecDeque<(f64, Vec<u8>)>,
    cam_queue: VecDeque<(f64, Vec<u8>, GnSource)>,
    /// Per user: CPM reports so far, the newest measurement of it delivered, the largest age.
    reports: Vec<u32>,
    last_info: Vec<Option<f64>>,
    max_gap_s: Vec<f64>,
    outliers: u32,
}

impl<'a> World<'a> {
    fn new(s: &'a Scenario, cfg: &'a CampaignConfig) -> Self {
        let frame = LocalFrame::new(ORIGIN.0, ORIGIN.1);
        let (plat, plon) = frame.to_wgs84(cfg.pole.position_m, ROAD_NORTH_M + 6.0);
        let n = s.users.len();
        Self {
            s,
            cfg,
            frame,
            pole_src: GnSource { station_id: 1001, station_type: cam::station_type::ROAD_SIDE_UNIT, position: GeoPosition::new(plat, plon) },
            noise: Rng::new(s.noise_seed),
            cpm_queue: VecDeque::new(),
            cam_queue: VecDeque::new(),
            reports: vec![0; n],
            last_info: vec![None; n],
            max_gap_s: vec![0.0; n],
            outliers: 0,
        }
    }

    /// An error inside ±`conf`, or an outlier 1.2–3× outside it.
    fn error(&mut self, conf: f64) -> f64 {
        if self.noise.chance(self.cfg.pole.outlier_rate) {
            self.outliers += 1;
            let sign = if self.noise.chance(0.5) { 1.0 } else { -1.0 };
            sign * conf * self.noise.range([1.2, 3.0])
        } else {
            // Strictly inside: 0.999 of the interval (the CPM codes confidence in cm).
            0.999 * conf * self.noise.signed()
        }
    }

    fn cam_of(&mut self, u: &RoadUser, t: f64, now_sys: std::time::SystemTime) -> anyhow::Result<Option<(Vec<u8>, GnSource)>> {
        let Some((x, v)) = u.state(t) else { return Ok(None) };
        let cfg = self.cfg;
        let pc = cfg.v2x.position_confidence_m;
        let (lat, lon) = self.frame.to_wgs84(x + 0.999 * pc * self.noise.signed(), ROAD_NORTH_M);
        let speed = (v.abs() + 0.999 * cfg.v2x.speed_confidence_mps * self.noise.signed()).max(0.0);
        let mut position = GeoPosition::new(lat, lon);
        (position.semi_major_m, position.semi_minor_m) = (pc, pc);
        let c = Cam {
            station_id: 20_000 + u.id as u32,
            station_type: match u.kind {
                Kind::Motorcycle => 4,
                Kind::Truck => 7,
                Kind::Cyclist => 2,
                Kind::Car => cam::station_type::PASSENGER_CAR,
            },
            generation_delta_time: TimestampIts::from_system_time(now_sys).generation_delta_time(),
            position,
            heading_deg: Some(if u.direction > 0.0 { 90.0 } else { 270.0 }),
            speed_mps: Some(speed),
            speed_confidence_mps: Some(cfg.v2x.speed_confidence_mps),
            length_m: None,
            width_m: None, path_history: None
        };
        Ok(Some((cam::encode_cam(&c)?, GnSource { station_id: c.station_id, station_type: c.station_type, position })))
    }

    fn cpm_at(&mut self, t: f64, now_sys: std::time::SystemTime) -> anyhow::Result<Vec<u8>> {
        let (cfg, scenario) = (self.cfg, self.s);
        let p = &cfg.pole;
        let mut objects = Vec::new();
        for (i, u) in scenario.users.iter().enumerate() {
            let Some((x, v)) = u.state(t) else { continue };
            let from_pole = (x - p.position_m).abs();
            if from_pole > p.camera_range_m || self.noise.chance(scenario.camera_miss) {
                continue;
            }
            let conf = (p.position_confidence_pct / 100.0 * from_pole).max(p.min_position_confidence_m);
            let ex = self.error(conf);
            self.reports[i] += 1;
            let velocity = (self.reports[i] > p.reports_without_speed).then(|| (v + self.error(p.speed_confidence_mps), 0.0));
            objects.push(PerceivedObjectReport {
                object_id: u.id,
                measurement_delta_ms: 0,
                x_m: x + ex - p.position_m,
                y_m: -6.0,
                position_confidence_m: conf,
                velocity_mps: velocity,
                velocity_confidence_mps: p.speed_confidence_mps,
                age_ms: 0,
                class: u.kind.class(),
                class_confidence_pct: 80,
                sensor_ids: vec![1],
                dimensions: Some(v2x::cpm::ObjectDimensions { length_m: 4.5, width_m: 1.8, length_confidence_m: 0.8, width_confidence_m: 0.2 }),
                heading_deg: None,
            });
        }
        let c = Cpm {
            station_id: self.pole_src.station_id,
            reference_time: TimestampIts::from_system_time(now_sys),
            reference_position: self.pole_src.position,
            sensors: vec![],
            total_objects: objects.len() as u8,
            objects,
            segment: None,
            originating_rsu: true,
        };
        Ok(cpm::encode_cpm(&c, CpmEncoding::Conformant)?)
    }

    /// Notes that a measurement of the users in `ids`, taken at `measured_t`, reached the robot.
    fn informed(&mut self, ids: impl Iterator<Item = u16>, measured_t: f64) {
        for id in ids {
            let i = id as usize - 1;
            if self.last_info[i].is_none_or(|l| measured_t > l) {
                self.last_info[i] = Some(measured_t);
            }
        }
    }
}

/// Runs one scenario; `log` receives the moderator's log lines when given.
pub fn run_scenario(s: &Scenario, cfg: &CampaignConfig, robot: &RobotConfig, mut log: Option<&mut Vec<crate::log::LogLine>>) -> anyhow::Result<ScenarioResult> {
    let mut bot = VirtualRobot::new(robot, Framing::Uper)?;
    let mut w = World::new(s, cfg);
    let zod_half = cfg.scenario.zod_length_m / 2.0;
    let d = cfg.scenario.duration_s;
    let tau_th = robot.decision.tau_th_s;
    let stale_s = robot.decision.stale_after_s;
    let max_age = robot.fusion.max_age_s;
    let cycle_s = robot.decision.cycle_ms as f64 / 1000.0;
    let horizon = cfg.scenario.tau_cross_s.max(tau_th + cfg.scenario.false_stop_margin_s);
    let intervals: Vec<Vec<[f64; 2]>> = s.users.iter().map(|u| zone_intervals(u, zod_half, d + horizon)).collect();
    let mut r = ScenarioResult { index: s.index, cpm_latency_s: s.cpm_latency_s, cpm_loss: s.cpm_loss, penetration: s.penetration, ..Default::default() };
    let mut next_cpm = 0.0;
    let mut next_cam: Vec<f64> = s.users.iter().map(|u| u.appears_s + u.cam_phase_s / u.cam_hz.unwrap_or(1.0)).collect();
    let (mut next_cycle, mut next_merge) = (cycle_s, 0.0);
    let mut stop_since: Option<f64> = None;
    let mut stop_starts: Vec<[f64; 2]> = Vec::new();
    let steps = (d / STEP_S).round() as u64;
    for step in 0..=steps {
        let t = step as f64 * STEP_S;
        let (_, now_sys) = bot.clock(t);
        for (i, u) in s.users.iter().enumerate() {
            if let Some(hz) = u.cam_hz {
                if t + 1e-9 >= next_cam[i] {
                    next_cam[i] += 1.0 / hz;
                    if !w.noise.chance(s.cam_loss) {
                        if let Some((bytes, src)) = w.cam_of(u, t, now_sys)? {
                            w.cam_queue.push_back((t + CAM_LATENCY_S, bytes, src));
                        }
                    }
                }
            }
        }
        let silent = s.pole_silent_at_s.is_some_and(|ts| t >= ts);
        if t + 1e-9 >= next_cpm {
            next_cpm += 1.0 / cfg.pole.cpm_hz;
            if !silent {
                let bytes = w.cpm_at(t, now_sys)?;
                if !w.noise.chance(s.cpm_loss) {
                    w.cpm_queue.push_back((t + s.cpm_latency_s, bytes));
                }
            }
        }
        while w.cam_queue.front().is_some_and(|(due, _, _)| *due <= t + 1e-9) {
            let (_, b, src) = w.cam_queue.pop_front().expect("checked");
            bot.deliver(t, MessageKind::Cam, &b, &src)?;
            w.informed(std::iter::once((src.station_id - 20_000) as u16), t - CAM_LATENCY_S);
        }
        while w.cpm_queue.front().is_some_and(|(due, _)| *due <= t + 1e-9) {
            let (_, b) = w.cpm_queue.pop_front().expect("checked");
            let ids: Vec<u16> = cpm::decode_cpm(&b).map(|c| c.objects.iter().map(|o| o.object_id).collect()).unwrap_or_default();
            let src = w.pole_src;
            bot.deliver(t, MessageKind::Cpm, &b, &src)?;
            w.informed(ids.into_iter(), t - s.cpm_latency_s);
        }
        // The age of the freshest measurement of each user within reach of the zone that has
        // reached the robot (what the robot must know about).
        for (i, u) in s.users.iter().enumerate() {
            if let Some((x, _)) = u.state(t) {
                if x.abs() <= zod_half + 30.0 * cfg.scenario.tau_cross_s {
                    let since = w.last_info[i].map_or(t - u.appears_s.max(0.0), |l| t - l);
                    w.max_gap_s[i] = w.max_gap_s[i].max(since);
                }
            }
        }
        if s.merge_active(t).is_some() && t + 1e-9 >= next_merge {
            next_merge = t + 0.1;
            bot.merge_signal(t);
        }
        if t + 1e-9 >= next_cycle {
            next_cycle += cycle_s;
            let c = bot.cycle(t);
            let stop = c.outcome.state == State::Danger;
            if let Some(l) = log.as_deref_mut() {
                l.push(c.line.clone());
            }
            bot.end_cycle();
            score_cycle(&mut r, s, &intervals, t, cycle_s, stop, cfg, tau_th);
            match (stop, stop_since) {
                (true, None) => stop_since = Some(t),
                (false, Some(a)) => {
                    stop_starts.push([a, t]);
                    stop_since = None;
                }
                _ => {}
            }
        }
    }
    if let Some(a) = stop_since {
        stop_starts.push([a, f64::INFINITY]);
    }
    r.warning_margins_s = warning_margins_s(s, &intervals, &stop_starts, d);
    beyond_reasons(&mut r, s, &w, &intervals, cfg, stale_s, max_age);
    Ok(r)
}

/// How long before each true zone entry (while a merge is requested, within the run) the STOP
/// that covers it began.
fn warning_margins_s(s: &Scenario, intervals: &[Vec<[f64; 2]>], stop_spans: &[[f64; 2]], duration_s: f64) -> Vec<f64> {
    intervals
        .iter()
        .flatten()
        .map(|iv| iv[0])
        .filter(|a| *a <= duration_s && s.merge_active(*a).is_some())
        .filter_map(|a| stop_spans.iter().find(|st| st[0] <= a && a <= st[1]).map(|st| a - st[0]))
        .collect()
}

#[allow(clippy::too_many_arguments)]
fn score_cycle(r: &mut ScenarioResult, s: &Scenario, intervals: &[Vec<[f64; 2]>], t: f64, dt: f64, stop: bool, cfg: &CampaignConfig, tau_th: f64) {
    if stop {
        r.stop_s += dt;
        if !threat(intervals, t, tau_th + cfg.scenario.false_stop_margin_s) {
            r.false_stop_s += dt;
        }
    }
    // A request counts from the robot's first decision cycle on it.
    let Some(start) = s.merge_active(t) else { return };
    if t < start + dt - 1e-9 {
        return;
    }
    r.request_s += dt;
    let danger = threat(intervals, t, cfg.scenario.tau_cross_s);
    if stop {
        r.stop_during_request_s += dt;
    } else if danger {
        r.unsafe_pass_s += dt;
    }
    if !danger {
        r.safe_request_s += dt;
        if !stop {
            r.pass_on_safe_request_s += dt;
        }
    }
}

fn beyond_reasons(r: &mut ScenarioResult, s: &Scenario, w: &World<'_>, intervals: &[Vec<[f64; 2]>], cfg: &CampaignConfig, stale_s: f64, max_age_s: f64) {
    if w.outliers > 0 {
        r.beyond.push(format!("{} CPM values outside their stated confidence", w.outliers));
    }
    if s.cpm_latency_s > stale_s {
        r.beyond.push(format!("CPM latency {:.2} s beyond the stale limit {stale_s} s", s.cpm_latency_s));
    }
    if let Some(ts) = s.pole_silent_at_s {
        r.beyond.push(format!("pole silent from {ts:.1} s"));
    }
    for (i, u) in s.users.iter().enumerate() {
        if w.max_gap_s[i] > max_age_s {
            r.beyond.push(format!("road user {}: freshest measurement {:.1} s old (limit {max_age_s} s)", u.id, w.max_gap_s[i]));
        }
        // Perceivable in time: connected, or inside the camera range tau_cross before entering.
        for iv in &intervals[i] {
            let t_seen = iv[0] - cfg.scenario.tau_cross_s;
            let in_range = |t: f64| u.state(t).is_some_and(|(x, _)| (x - cfg.pole.position_m).abs() <= cfg.pole.camera_range_m);
            if u.cam_hz.is_none() && t_seen >= u.appears_s && !in_range(t_seen) {
                r.beyond.push(format!("road user {} entered the zone at {:.1} s, out of every sensor's reach {} s before", u.id, iv[0], cfg.scenario.tau_cross_s));
            }
        }
    }
}

// ---------------------------------------------------------------- the campaign

#[derive(Debug, Clone, Serialize)]
pub struct ConditionRow {
    pub condition: String,
    pub bin: String,
    pub scenarios: usize,
    pub unsafe_pass_scenarios: usize,
    pub unsafe_pass_scenarios_beyond: usize,
    pub false_stop_share: Option<f64>,
    pub availability: Option<f64>,
    pub min_warning_margin_s: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct CampaignReport {
    pub scenarios: usize,
    pub seed: u64,
    pub unsafe_pass_scenarios: usize,
    pub unsafe_pass_s: f64,
    pub unsafe_pass_scenarios_beyond: usize,
    pub unsafe_pass_s_beyond: f64,
    pub scenarios_beyond: usize,
    /// Of the scenarios beyond their stated confidence, how many showed STOP through all of
    /// their merge requests (the fail-safe held).
    pub beyond_all_requests_stopped: usize,
    pub min_warning_margin_s: Option<f64>,
    pub p5_warning_margin_s: Option<f64>,
    pub false_stop_share: Option<f64>,
    /// The same over the scenarios within their stated confidence only (the fail-safe STOPs
    /// of the others are false by construction when no one comes).
    pub false_stop_share_within: Option<f64>,
    pub availability: Option<f64>,
    pub availability_within: Option<f64>,
    pub runtime_s: f64,
    pub targets: Targets,
    pub by_condition: Vec<ConditionRow>,
    /// Replayable files of the scenarios with an unsafe PASS.
    pub failing: Vec<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Targets {
    pub zero_unsafe_pass_within_confidence: bool,
    pub false_stop_share_at_most_10pct: bool,
    pub runtime_per_10000_s: f64,
    pub runtime_10000_within_60s: bool,
}

fn percentile(mut v: Vec<f64>, p: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let rank = ((p / 100.0) * v.len() as f64).ceil().max(1.0) as usize;
    Some(v[rank.min(v.len()) - 1])
}

fn share(num: f64, den: f64) -> Option<f64> {
    (den > 0.0).then(|| (num / den * 10_000.0).round() / 10_000.0)
}

/// Runs scenarios `0..n` of `seed` on `threads` threads.
pub fn run_all(cfg: &CampaignConfig, n: u64, seed: u64, threads: usize) -> anyhow::Result<Vec<(Scenario, ScenarioResult)>> {
    let robot = cfg.robot_config()?;
    let threads = threads.clamp(1, 64) as u64;
    let parts: Vec<anyhow::Result<Vec<(Scenario, ScenarioResult)>>> = std::thread::scope(|sc| {
        let handles: Vec<_> = (0..threads)
            .map(|k| {
                let robot = &robot;
                sc.spawn(move || {
                    let mut out = Vec::new();
                    let mut i = k;
                    while i < n {
                        let s = Scenario::sample(cfg, seed, i);
                        let r = run_scenario(&s, cfg, robot, None).with_context(|| format!("scenario {i}"))?;
                        out.push((s, r));
                        i += threads;
                    }
                    Ok(out)
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap_or_else(|_| Err(anyhow!("a campaign thread panicked")))).collect()
    });
    let mut all = Vec::with_capacity(n as usize);
    for p in parts {
        all.extend(p?);
    }
    all.sort_by_key(|(s, _)| s.index);
    Ok(all)
}

/// Scores the results; writes the failing scenarios into `out`/failing.
pub fn report(results: &[(Scenario, ScenarioResult)], seed: u64, runtime_s: f64, out: Option<&Path>) -> anyhow::Result<CampaignReport> {
    let within = |r: &ScenarioResult| r.beyond.is_empty();
    let unsafe_within: Vec<&(Scenario, ScenarioResult)> = results.iter().filter(|(_, r)| r.unsafe_pass_s > 0.0 && within(r)).collect();
    let unsafe_beyond: Vec<&(Scenario, ScenarioResult)> = results.iter().filter(|(_, r)| r.unsafe_pass_s > 0.0 && !within(r)).collect();
    let mut failing = Vec::new();
    if let Some(dir) = out {
        let dir = dir.join("failing");
        std::fs::create_dir_all(&dir).with_context(|| format!("campaign --out {}", dir.display()))?;
        for (s, r) in unsafe_within.iter().chain(unsafe_beyond.iter()) {
            let p: PathBuf = dir.join(format!("scenario-{}-{}.json", s.seed, s.index));
            std::fs::write(&p, serde_json::to_string_pretty(&serde_json::json!({"scenario": s, "result": r}))?)?;
            failing.push(p.display().to_string());
        }
    }
    if let Some(dir) = out {
        let lines: Vec<String> = results.iter().map(|(_, r)| serde_json::to_string(r)).collect::<Result<_, _>>()?;
        std::fs::write(dir.join("results.jsonl"), lines.join("\n") + "\n")?;
    }
    let margins: Vec<f64> = results.iter().flat_map(|(_, r)| r.warning_margins_s.iter().copied()).collect();
    // (+ 0.0: an empty float sum is −0.0.)
    let sum = |f: fn(&ScenarioResult) -> f64| results.iter().map(|(_, r)| f(r)).sum::<f64>() + 0.0;
    let sum_within = |f: fn(&ScenarioResult) -> f64| results.iter().filter(|(_, r)| within(r)).map(|(_, r)| f(r)).sum::<f64>() + 0.0;
    let false_stop_share = share(sum(|r| r.false_stop_s), sum(|r| r.stop_s));
    let n = results.len();
    let beyond: Vec<&ScenarioResult> = results.iter().map(|(_, r)| r).filter(|r| !within(r)).collect();
    let runtime_per_10000_s = if n > 0 { runtime_s * 10_000.0 / n as f64 } else { 0.0 };
    Ok(CampaignReport {
        scenarios: n,
        seed,
        unsafe_pass_scenarios: unsafe_within.len(),
        unsafe_pass_s: (unsafe_within.iter().map(|(_, r)| r.unsafe_pass_s).sum::<f64>() * 1000.0).round() / 1000.0 + 0.0,
        unsafe_pass_scenarios_beyond: unsafe_beyond.len(),
        unsafe_pass_s_beyond: (unsafe_beyond.iter().map(|(_, r)| r.unsafe_pass_s).sum::<f64>() * 1000.0).round() / 1000.0 + 0.0,
        scenarios_beyond: beyond.len(),
        beyond_all_requests_stopped: beyond.iter().filter(|r| r.request_s > 0.0 && (r.stop_during_request_s - r.request_s).abs() < 1e-6).count(),
        min_warning_margin_s: margins.iter().copied().reduce(f64::min),
        p5_warning_margin_s: percentile(margins, 5.0),
        false_stop_share,
        false_stop_share_within: share(sum_within(|r| r.false_stop_s), sum_within(|r| r.stop_s)),
        availability: share(sum(|r| r.pass_on_safe_request_s), sum(|r| r.safe_request_s)),
        availability_within: share(sum_within(|r| r.pass_on_safe_request_s), sum_within(|r| r.safe_request_s)),
        runtime_s: (runtime_s * 1000.0).round() / 1000.0,
        targets: Targets {
            zero_unsafe_pass_within_confidence: unsafe_within.is_empty(),
            false_stop_share_at_most_10pct: false_stop_share.is_none_or(|s| s <= 0.10),
            runtime_per_10000_s: (runtime_per_10000_s * 10.0).round() / 10.0,
            runtime_10000_within_60s: runtime_per_10000_s <= 60.0,
        },
        by_condition: by_condition(results),
        failing,
    })
}

/// The same figures by CPM latency, CPM loss and V2X penetration bins.
fn by_condition(results: &[(Scenario, ScenarioResult)]) -> Vec<ConditionRow> {
    type Key = fn(&ScenarioResult) -> f64;
    let conditions: [(&str, Key, [f64; 4]); 3] = [
        ("cpm_latency_s", |r| r.cpm_latency_s, [0.0, 0.5, 1.0, 1.5]),
        ("cpm_loss", |r| r.cpm_loss, [0.0, 0.15, 0.3, 0.5]),
        ("v2x_penetration", |r| r.penetration, [0.0, 0.34, 0.67, 1.0]),
    ];
    let mut rows = Vec::new();
    for (name, key, edges) in conditions {
        for b in 0..3 {
            let (lo, hi) = (edges[b], edges[b + 1]);
            let sel: Vec<&ScenarioResult> = results.iter().map(|(_, r)| r).filter(|r| key(r) >= lo && (key(r) < hi || (b == 2 && key(r) <= hi))).collect();
            let sum = |f: fn(&ScenarioResult) -> f64| sel.iter().map(|r| f(r)).sum::<f64>();
            rows.push(ConditionRow {
                condition: name.into(),
                bin: format!("[{lo}, {hi}{}", if b == 2 { "]" } else { ")" }),
                scenarios: sel.len(),
                unsafe_pass_scenarios: sel.iter().filter(|r| r.unsafe_pass_s > 0.0 && r.beyond.is_empty()).count(),
                unsafe_pass_scenarios_beyond: sel.iter().filter(|r| r.unsafe_pass_s > 0.0 && !r.beyond.is_empty()).count(),
                false_stop_share: share(sum(|r| r.false_stop_s), sum(|r| r.stop_s)),
                availability: share(sum(|r| r.pass_on_safe_request_s), sum(|r| r.safe_request_s)),
                min_warning_margin_s: sel.iter().flat_map(|r| r.warning_margins_s.iter().copied()).reduce(f64::min),
            });
        }
    }
    rows
}

/// Markdown table of the report (README and RESULTS.md).
pub fn markdown(r: &CampaignReport) -> String {
    let f = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.3}"));
    let mut s = format!(
        "| figure | value |\n|---|---|\n| scenarios | {} (seed {}) |\n| unsafe PASS, within stated confidence | {} scenarios, {:.2} s |\n| scenarios beyond confidence / stale limit | {} ({} of them STOPped through every merge request) |\n| unsafe PASS, beyond | {} scenarios, {:.2} s |\n| warning margin min / p5 | {} / {} s |\n| false STOP share, all / within confidence | {} / {} |\n| availability, all / within confidence | {} / {} |\n| runtime | {:.1} s ({:.1} s per 10,000) |\n\n",
        r.scenarios, r.seed, r.unsafe_pass_scenarios, r.unsafe_pass_s, r.scenarios_beyond, r.beyond_all_requests_stopped, r.unsafe_pass_scenarios_beyond, r.unsafe_pass_s_beyond,
        f(r.min_warning_margin_s), f(r.p5_warning_margin_s), f(r.false_stop_share), f(r.false_stop_share_within), f(r.availability), f(r.availability_within), r.runtime_s, r.targets.runtime_per_10000_s
    );
    s.push_str("| condition | bin | scenarios | unsafe PASS (within / beyond) | false STOP share | availability | min margin (s) |\n|---|---|---|---|---|---|---|\n");
    for c in &r.by_condition {
        s.push_str(&format!("| {} | {} | {} | {} / {} | {} | {} | {} |\n", c.condition, c.bin, c.scenarios, c.unsafe_pass_scenarios, c.unsafe_pass_scenarios_beyond, f(c.false_stop_share), f(c.availability), f(c.min_warning_margin_s)));
    }
    s
}

/// Bar charts of false STOP share and availability by condition bin.
pub fn plot(r: &CampaignReport, path: &Path) -> anyhow::Result<()> {
    use plotters::prelude::*;
    let draw = |labels: bool| -> Result<(), Box<dyn std::error::Error>> {
        let root = BitMapBackend::new(path, (1200, 420)).into_drawing_area();
        root.fill(&WHITE)?;
        let panels = root.split_evenly((1, 3));
        for (panel, cond) in panels.iter().zip(["cpm_latency_s", "cpm_loss", "v2x_penetration"]) {
            let rows: Vec<&ConditionRow> = r.by_condition.iter().filter(|c| c.condition == cond).collect();
            let mut b = ChartBuilder::on(panel);
            b.margin(12);
            if labels {
                b.caption(format!("by {cond}: false STOP share (red), availability (blue)"), ("sans-serif", 14)).x_label_area_size(30).y_label_area_size(40);
            }
            let mut chart = b.build_cartesian_2d(0.0..3.0f64, 0.0..1.0f64)?;
            if labels {
                chart.configure_mesh().disable_x_mesh().x_labels(0).draw()?;
                for (i, c) in rows.iter().enumerate() {
                    chart.draw_series(std::iter::once(Text::new(c.bin.clone(), (i as f64 + 0.3, 0.97), ("sans-serif", 13))))?;
                }
            }
            for (i, c) in rows.iter().enumerate() {
                let x = i as f64;
                if let Some(v) = c.false_stop_share {
                    chart.draw_series(std::iter::once(Rectangle::new([(x + 0.15, 0.0), (x + 0.45, v)], RED.mix(0.7).filled())))?;
                }
                if let Some(v) = c.availability {
                    chart.draw_series(std::iter::once(Rectangle::new([(x + 0.55, 0.0), (x + 0.85, v)], BLUE.mix(0.7).filled())))?;
                }
            }
        }
        root.present()?;
        Ok(())
    };
    draw(true)
        .or_else(|e| {
            tracing::warn!("plot labels unavailable ({e}); drawing without text");
            draw(false)
        })
        .map_err(|e| anyhow!("plot {}: {e}", path.display()))
}

/// Reads a scenario file written by a campaign (`failing/scenario-*.json`, or a bare scenario).
pub fn read_scenario(path: &Path) -> anyhow::Result<Scenario> {
    let text = std::fs::read_to_string(path).with_context(|| format!("replay {}", path.display()))?;
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| anyhow!("replay {}: {e}", path.display()))?;
    serde_json::from_value(v.get("scenario").cloned().unwrap_or(v)).map_err(|e| anyhow!("replay {}: not a campaign scenario: {e}", path.display()))
}

/// Re-runs one scenario; writes its moderator log (`replay-SEED-INDEX.jsonl`) and the scenario
/// into `out`.
pub fn replay(s: &Scenario, cfg: &CampaignConfig, out: Option<&Path>) -> anyhow::Result<ScenarioResult> {
    let robot = cfg.robot_config()?;
    let mut lines = Vec::new();
    let r = run_scenario(s, cfg, &robot, Some(&mut lines))?;
    if let Some(dir) = out {
        std::fs::create_dir_all(dir).with_context(|| format!("--out {}", dir.display()))?;
        std::fs::write(dir.join(format!("scenario-{}-{}.json", s.seed, s.index)), serde_json::to_string_pretty(&serde_json::json!({"scenario": s, "result": &r}))?)?;
        let p = dir.join(format!("replay-{}-{}.jsonl", s.seed, s.index));
        let mut w = crate::log::LogWriter::create(&p.display().to_string(), &p)?;
        for l in &lines {
            w.write(l)?;
        }
    }
    Ok(r)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trajectories_follow_their_motion() {
        let u = RoadUser { id: 1, kind: Kind::Car, direction: 1.0, x0_m: -100.0, appears_s: 1.0, speed_mps: 10.0, motion: Motion::Cruise, cam_hz: None, cam_phase_s: 0.0 };
        assert_eq!(u.state(0.5), None);
        assert_eq!(u.state(3.0), Some((-80.0, 10.0)));
        let b = RoadUser { motion: Motion::BrakeToStop { brake_at_s: 5.0, decel_mps2: 5.0 }, ..u.clone() };
        // 50 m cruising, then 10 m of braking: stops at −40 m.
        let (x, v) = b.state(20.0).unwrap();
        assert!((x + 40.0).abs() < 1e-9 && v == 0.0);
        let a = RoadUser { motion: Motion::Accelerate { accel_mps2: 2.0, top_speed_mps: 20.0, from_s: 1.0 }, direction: -1.0, x0_m: 100.0, ..u };
        // 1 s cruising (10 m), 5 s accelerating to 20 m/s (75 m), 1 s at 20 m/s.
        let (x, v) = a.state(8.0).unwrap();
        assert!((x - (100.0 - 105.0)).abs() < 1e-9 && (v + 20.0).abs() < 1e-9, "{x} {v}");
    }

    #[test]
    fn scenarios_repeat_and_results_score() {
        let cfg = CampaignConfig::default();
        assert_eq!(Scenario::sample(&cfg, 1, 42), Scenario::sample(&cfg, 1, 42));
        assert_ne!(Scenario::sample(&cfg, 1, 42), Scenario::sample(&cfg, 1, 43));
        let all = run_all(&cfg, 40, 1, 2).unwrap();
        assert_eq!(all.len(), 40);
        let r = report(&all, 1, 1.0, None).unwrap();
        assert_eq!(r.by_condition.iter().filter(|c| c.condition == "cpm_loss").map(|c| c.scenarios).sum::<usize>(), 40);
        assert!(r.availability.is_some() && r.false_stop_share.is_some());
    }

    #[test]
    fn a_blind_robot_is_caught_passing() {
        // The scorer must be able to fail: a robot that never hears the pole and has τ_th 0
        // lets a connected-less car through while a merge is requested.
        let mut cfg = CampaignConfig::default();
        cfg.pole.outlier_rate = 0.0;
        cfg.moderator.decision = Some(toml::from_str("tau_th_s = 0.01\nstale_after_s = 100.0").unwrap());
        let s = Scenario {
            index: 0,
            seed: 0,
            users: vec![RoadUser { id: 1, kind: Kind::Car, direction: 1.0, x0_m: -120.0, appears_s: 0.0, speed_mps: 15.0, motion: Motion::Cruise, cam_hz: None, cam_phase_s: 0.0 }],
            merges: vec![[1.0, 12.0]],
            penetration: 0.0,
            cam_loss: 0.0,
            cpm_loss: 0.0,
            cpm_latency_s: 0.1,
            camera_miss: 0.0,
            pole_silent_at_s: None,
            noise_seed: 3,
        };
        let robot = cfg.robot_config().unwrap();
        let r = run_scenario(&s, &cfg, &robot, None).unwrap();
        assert!(r.unsafe_pass_s > 1.0, "{r:?}");
        // With the real τ_th the same scenario is safe.
        let cfg = CampaignConfig { moderator: Default::default(), ..cfg };
        let r = run_scenario(&s, &cfg, &cfg.robot_config().unwrap(), None).unwrap();
        assert_eq!(r.unsafe_pass_s, 0.0, "{r:?}");
        assert!(r.beyond.is_empty(), "{:?}", r.beyond);
        assert_eq!(r.warning_margins_s.len(), 1);
    }
}
