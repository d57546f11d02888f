//! The robot's config (`configs/robot.toml`): one loader, `deny_unknown_fields`, every section
//! checking itself into one problem list ([`v2x::problems`]), and errors that name the file,
//! the key and the value — all of them at once, as `polecam check` does.

use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;

use crate::decision::DecisionConfig;
use crate::geo::{LocalFrame, RoadLine};
use crate::gesture::SinkSpec;
use crate::ros::{InputDecoder, RosLinkConfig, RosSection};
use crate::track::TrackParams;
use crate::world::{ClassBounds, Freshness, FusionParams, ThreatClass, ThreatModel};

pub use v2x::problems::ConfigError;
use v2x::problems::{quoted, Problems};

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    pub station_id: u32,
    pub obu: ObuSection,
    pub map: MapSection,
    #[serde(default)]
    pub decision: DecisionSection,
    /// The site's manoeuvres: their clearing times and the driving side ([`crate::manoeuvre`]).
    #[serde(default)]
    pub manoeuvre: crate::manoeuvre::ManoeuvreSection,
    #[serde(default)]
    pub fusion: FusionSection,
    /// What each class of road user can physically do towards the zone (the threat model).
    #[serde(default)]
    pub envelope: EnvelopeSection,
    #[serde(default)]
    pub merge: MergeSection,
    #[serde(default)]
    pub gesture: GestureSection,
    #[serde(default)]
    pub repeater: RepeaterSection,
    #[serde(default)]
    pub cam: CamSection,
    #[serde(default)]
    pub log: LogSection,
    #[serde(default)]
    pub telemetry: TelemetrySection,
    #[serde(default)]
    pub pose: PoseSection,
    /// The robot's ROS graph through rosbridge (gestures, state, pose and merge inputs).
    #[serde(default)]
    pub ros: RosSection,
    /// TS 103 097: verify what arrives, sign what the robot sends (`gn` / `eth://`).
    #[serde(default)]
    pub security: v2x::security::SecurityConfig,
    /// A broker as a second input beside the OBU (CPM/CAM/DENM from the tiles around the
    /// Zone of Danger), and an output for the state and the gestures.
    #[serde(default)]
    pub mqtt: v2x::mqtt::MqttConfig,
    /// Record every input and decision into an MCAP file (`moderator run --record` sets it).
    #[serde(default)]
    pub record: RecordSection,
    #[serde(skip)]
    pub source_path: PathBuf,
}

/// `[record]`: the robot's recording (`moderator replay FILE` re-runs it).
#[derive(Debug, Clone, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct RecordSection {
    /// The MCAP file; absent = no recording.
    pub path: Option<String>,
    /// The incident recorder: the last seconds kept in memory, written to `dir` on a STOP or a
    /// received DENM, within a disk budget.
    pub incidents: Option<v2x::recording::IncidentConfig>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObuSection {
    /// Where the OBU delivers received messages to us.
    pub listen: String,
    /// The OBU's input for what we send (DENM repeats, own CAMs).
    pub send: String,
    #[serde(default)]
    pub framing: v2x::framing::Framing,
    #[serde(default)]
    pub pcap: Option<String>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapSection {
    /// Robot standby position [lat, lon] (WGS84 degrees).
    pub robot: [f64; 2],
    /// Main road centre line, [[lat, lon], ...] in the direction the along-road x grows.
    pub road: Vec<[f64; 2]>,
    /// Zone of Danger: along the road × across it, centred on the robot's projection.
    /// Default 50 m × 50 m (seed paper: an 80 km/h vehicle's reaction plus braking distance).
    #[serde(default = "default_zod_side_m")]
    pub zod_length_m: f64,
    #[serde(default = "default_zod_side_m")]
    pub zod_width_m: f64,
    /// The site's poles, as far as `moderator check` and the start log need them: where each
    /// stands and how far its two cameras (one each way along the road) state they perceive.
    /// The running robot uses what their CPMs state, not this.
    #[serde(default)]
    pub poles: Vec<PoleSpec>,
}

/// `[[map.poles]]`: one pole of the site.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoleSpec {
    /// [lat, lon] (WGS84 degrees).
    pub position: [f64; 2],
    /// The range its CPMs state (polecam: the calibrated range plus `report_margin_pct`, or
    /// `max_report_range_m`), m.
    pub range_m: f64,
}
fn default_zod_side_m() -> f64 {
    50.0
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DecisionSection {
    /// The robot's walk from its standby point (`map.robot`) to its blocking position at the
    /// lane's edge by the gate (s). It sets out when a merge is signalled; the horizon of a
    /// request carries what is left of it. (The seed paper's τ_th, 5 s, was this walk and the
    /// gesture together, for every request.)
    pub standby_to_block_s: f64,
    /// Raising the STOP sign once in place (s): part of every horizon.
    pub gesture_s: f64,
    /// How long the robot stays in its blocking position after the last merge before it walks
    /// back to standby (s).
    pub stay_in_place_s: f64,
    pub hold_down_s: f64,
    /// No CPM for longer than this while a merge is signalled = fail-safe STOP.
    pub stale_after_s: f64,
    pub cycle_ms: u64,
}
impl Default for DecisionSection {
    fn default() -> Self {
        Self {
            standby_to_block_s: 3.0,
            gesture_s: 0.5,
            stay_in_place_s: 30.0,
            hold_down_s: 0.5,
            stale_after_s: 1.0,
            cycle_ms: 100,
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FusionSection {
    /// ε: minimum distance in (x, v·speed_scale) between a camera object and every V2X object.
    pub epsilon: f64,
    /// Metres per m/s when mixing position and speed differences.
    pub speed_scale_s: f64,
    /// Objects measured longer ago than this are forgotten; messages older than this on
    /// arrival are refused (counted).
    pub max_age_s: f64,
    /// Messages measured later than the receive time by more than this are refused (clock
    /// error; counted).
    pub max_future_s: f64,
    /// Worst-case ZoD timing, kept physical: the site's speed limit and the factor on it that
    /// the fastest (speeding) vehicle reaches — the speed cap of the worst case, and the speed
    /// assumed for an object whose speed is unknown.
    pub speed_limit_kmh: f64,
    pub speed_limit_factor: f64,
    /// The hardest any road user brakes (m/s²): one leaving the zone counts as gone only once
    /// it would have left even braking this hard. 10 m/s² ≈ 1 g, the friction limit on dry
    /// asphalt.
    pub max_decel_mps2: f64,
    /// Object permanence: an object no longer reported is kept as a hypothesis this long at
    /// most while it may still reach the zone (s).
    pub permanence_s: f64,
    /// The robot's own track of each pole object: the white-noise jerk's standard deviation
    /// of its constant-acceleration model (m/s³).
    pub track_jerk_sd_mps3: f64,
    /// Where the speed cap learned from the site's measured speeds is kept across restarts
    /// (JSON; relative to this file); absent = not learned, the limit × factor throughout.
    pub speed_cap_state: Option<String>,
    /// The percentile of a lane's measured speeds that becomes its cap, once it has seen
    /// `cap_min_samples` speeds (one per road user and second); never below the limit.
    pub cap_percentile: f64,
    pub cap_min_samples: u64,
    /// Each approach is open at the far edge of what the poles' CPMs state they perceive
    /// (TS 103 324 sensor information): a road user may be just beyond it at the cap. Off
    /// only to replicate the seed paper's robot, which took no object for no road user.
    pub open_ends: bool,
}

impl Default for FusionSection {
    fn default() -> Self {
        Self {
            epsilon: 5.0,
            speed_scale_s: 1.0,
            max_age_s: 1.5,
            max_future_s: 0.25,
            speed_limit_kmh: 50.0,
            speed_limit_factor: 1.5,
            max_decel_mps2: 10.0,
            permanence_s: 6.0,
            track_jerk_sd_mps3: 1.0,
            speed_cap_state: None,
            cap_percentile: 99.9,
            cap_min_samples: 2000,
            open_ends: true,
        }
    }
}

/// `[envelope.<class>]`: one class's bounds, each key replacing the built-in value
/// ([`EnvelopeSection::builtin`]).
#[derive(Debug, Clone, Copy, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct ClassBoundsSection {
    pub max_accel_mps2: Option<f64>,
    pub max_specific_power_w_per_kg: Option<f64>,
    pub max_jerk_mps3: Option<f64>,
    pub max_speed_mps: Option<f64>,
}

/// `[envelope]`: the threat model's bounds per class of road user. An object of unknown class
/// is granted the widest of them all (every bound at its largest).
#[derive(Debug, Clone, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct EnvelopeSection {
    pub pedestrian: ClassBoundsSection,
    pub bicycle: ClassBoundsSection,
    pub motorcycle: ClassBoundsSection,
    pub car: ClassBoundsSection,
    pub van: ClassBoundsSection,
    pub heavy_vehicle: ClassBoundsSection,
}

impl EnvelopeSection {
    /// The built-in bounds and where they come from. `inf` = no such bound.
    ///
    /// - Jerk, every motor vehicle: 12 m/s³ ≈ 1.2 g/s, the rate at which UN R157's reference
    ///   driver (ALKS, Annex 3) builds up braking — a driver's foot on a pedal changes the
    ///   acceleration no faster; the naturalistic data show large positive (throttle) jerks to
    ///   be rarer than negative ones (Feng et al., "Can vehicle longitudinal jerk be used to
    ///   identify aggressive drivers?", Accid. Anal. Prev. 104, 2017), so the braking figure
    ///   bounds the throttle too. From a known acceleration the bound is reached no sooner.
    /// - Car: 3 m/s², the top of the maximum accelerations observed from low speed, and
    ///   40 W/kg, which keeps them to 13 m/s and falls as P/v beyond: observed maximum
    ///   accelerations fall with speed (Bokare & Maurya, "Acceleration-deceleration behaviour
    ///   of various vehicle types", Transp. Res. Procedia 25, 2017).
    /// - Van: a car's envelope (no separate source; a van is not quicker than a car).
    /// - Bus or truck: 1.5 m/s² and 20 W/kg (an empty 12 t city bus with 220 kW has 18 W/kg,
    ///   a 40 t truck with 330 kW 8 W/kg; the same study observes heavy vehicles' maximum
    ///   accelerations well below cars'), and 27.8 m/s: the speed limiter every bus and truck
    ///   in the EU carries (Directive 92/6/EEC as amended by 2002/85/EC: 90 km/h for trucks,
    ///   100 km/h for buses).
    /// - Motorcycle: 4 m/s² at every speed (a motorcycle's power-to-weight is several times a
    ///   car's, so no power bound), a margin over a car's; a sports bike can do more, and the
    ///   beyond-envelope campaign measures what that costs.
    /// - Pedestrian and bicycle: 1 m/s² up to 12 m/s (e-bikes), as the robot has always
    ///   assumed for vulnerable road users; no jerk bound.
    pub fn builtin(c: ThreatClass) -> ClassBounds {
        let inf = f64::INFINITY;
        let motor = |a: f64, p: f64, top: f64| ClassBounds {
            max_accel_mps2: a,
            max_specific_power_w_per_kg: p,
            max_jerk_mps3: 12.0,
            max_speed_mps: top,
        };
        match c {
            ThreatClass::Car | ThreatClass::Van => motor(3.0, 40.0, inf),
            ThreatClass::HeavyVehicle => motor(1.5, 20.0, 100.0 / 3.6),
            ThreatClass::Motorcycle => motor(4.0, inf, inf),
            ThreatClass::Pedestrian | ThreatClass::Bicycle => ClassBounds {
                max_accel_mps2: 1.0,
                max_specific_power_w_per_kg: inf,
                max_jerk_mps3: inf,
                max_speed_mps: 12.0,
            },
            ThreatClass::Unknown => {
                ClassBounds::widest(&ThreatClass::ALL[..6].iter().map(|&c| Self::builtin(c)).collect::<Vec<_>>())
            }
        }
    }

    fn section(&self, c: ThreatClass) -> Option<&ClassBoundsSection> {
        Some(match c {
            ThreatClass::Pedestrian => &self.pedestrian,
            ThreatClass::Bicycle => &self.bicycle,
            ThreatClass::Motorcycle => &self.motorcycle,
            ThreatClass::Car => &self.car,
            ThreatClass::Van => &self.van,
            ThreatClass::HeavyVehicle => &self.heavy_vehicle,
            ThreatClass::Unknown => return None,
        })
    }

    /// Every class's effective bounds, in [`ThreatClass`] order; unknown = the widest.
    pub fn classes(&self) -> [ClassBounds; 7] {
        let mut out = [ClassBounds::STILL; 7];
        for (i, c) in ThreatClass::ALL.iter().enumerate().take(6) {
            let b = Self::builtin(*c);
            let o = self.section(*c).copied().unwrap_or_default();
            out[i] = ClassBounds {
                max_accel_mps2: o.max_accel_mps2.unwrap_or(b.max_accel_mps2),
                max_specific_power_w_per_kg: o.max_specific_power_w_per_kg.unwrap_or(b.max_specific_power_w_per_kg),
                max_jerk_mps3: o.max_jerk_mps3.unwrap_or(b.max_jerk_mps3),
                max_speed_mps: o.max_speed_mps.unwrap_or(b.max_speed_mps),
            };
        }
        out[6] = ClassBounds::widest(&out[..6]);
        out
    }

    fn validate(&self, out: &mut Problems) {
        for c in &ThreatClass::ALL[..6] {
            let Some(o) = self.section(*c) else { continue };
            for (k, v) in [
                ("max_accel_mps2", o.max_accel_mps2),
                ("max_specific_power_w_per_kg", o.max_specific_power_w_per_kg),
                ("max_jerk_mps3", o.max_jerk_mps3),
                ("max_speed_mps", o.max_speed_mps),
            ] {
                if let Some(v) = v {
                    let ok = if k == "max_accel_mps2" { v >= 0.0 && v.is_finite() } else { v > 0.0 };
                    out.require(
                        ok,
                        format!("envelope.{}.{k}", c.name()),
                        v,
                        "must be positive (inf = no bound; an acceleration may be 0)",
                    );
                }
            }
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MergeSection {
    /// UDP/JSON merge signal input, `udp://HOST:PORT` (datagrams `{"merge": true}`).
    pub listen: Option<String>,
    /// Or a replay file: JSON lines `{"t_s": 3.0, "merge": true}` relative to start.
    pub replay: Option<String>,
    /// A merge signal lasts this long after its last `true` datagram.
    pub hold_s: f64,
}
impl Default for MergeSection {
    fn default() -> Self {
        Self { listen: Default::default(), replay: Default::default(), hold_s: 0.5 }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GestureSection {
    /// `log`, `udp://HOST:PORT` or `ws://HOST:PORT/TOPIC` (rosbridge v2).
    pub sink: String,
}
impl Default for GestureSection {
    fn default() -> Self {
        Self { sink: "log".into() }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RepeaterSection {
    pub enabled: bool,
    pub min_interval_ms: u64,
    pub hop_limit: u8,
    /// A DENM without a GeoBroadcast area is repeated only while its event is this close.
    pub relevance_m: f64,
    /// A GeoBroadcast is repeated while the robot is inside its area or this close to it.
    pub near_area_m: f64,
}
impl Default for RepeaterSection {
    fn default() -> Self {
        Self { enabled: true, min_interval_ms: 100, hop_limit: 1, relevance_m: 2_000.0, near_area_m: 200.0 }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CamSection {
    pub enabled: bool,
}
impl Default for CamSection {
    fn default() -> Self {
        Self { enabled: true }
    }
}

#[derive(Debug, Clone, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct LogSection {
    /// JSON lines, one per cycle; `-` = stdout; absent = no log file.
    pub path: Option<String>,
}

/// `[pose]`: the robot's localisation as UDP/JSON datagrams (see `pose.rs`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PoseSection {
    /// `udp://HOST:PORT`; absent = the standby point `map.robot` is where the robot is.
    pub listen: Option<String>,
    /// A pose older than this is not used (the standby point is, and health says so).
    pub stale_after_s: f64,
}
impl Default for PoseSection {
    fn default() -> Self {
        Self { listen: Default::default(), stale_after_s: 1.0 }
    }
}

#[derive(Debug, Clone, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct TelemetrySection {
    /// Health and Prometheus metrics, e.g. "127.0.0.1:9101"; absent = none.
    pub listen: Option<String>,
}

/// `[lat, lon]` in WGS84 degrees.
fn check_lat_lon(out: &mut Problems, key: &str, v: [f64; 2]) {
    out.require(
        v[0].abs() <= 90.0 && v[1].abs() <= 180.0 && v[0].is_finite() && v[1].is_finite(),
        key,
        format!("{v:?}"),
        "not a [lat, lon] in degrees",
    );
}

fn check_positive(out: &mut Problems, key: &str, v: f64) {
    out.require(v > 0.0 && v.is_finite(), key, v, "must be positive");
}

fn check_not_negative(out: &mut Problems, key: &str, v: f64) {
    out.require(v >= 0.0 && v.is_finite(), key, v, "must not be negative");
}

impl ObuSection {
    fn validate(&self, out: &mut Problems) {
        for (k, v) in [("obu.listen", &self.listen), ("obu.send", &self.send)] {
            out.check(v2x::link::parse_obu_url(v).map(drop), k, quoted(v));
        }
        if let Ok(send) = v2x::link::parse_obu_url(&self.send) {
            out.check(v2x::link::check_framing(&send, self.framing), "obu.framing", format!("{:?}", self.framing));
        }
    }
}

impl MapSection {
    fn validate(&self, out: &mut Problems) {
        check_lat_lon(out, "map.robot", self.robot);
        for (i, q) in self.road.iter().enumerate() {
            check_lat_lon(out, &format!("map.road[{i}]"), *q);
        }
        check_positive(out, "map.zod_length_m", self.zod_length_m);
        check_positive(out, "map.zod_width_m", self.zod_width_m);
        for (i, p) in self.poles.iter().enumerate() {
            check_lat_lon(out, &format!("map.poles[{i}].position"), p.position);
            check_positive(out, &format!("map.poles[{i}].range_m"), p.range_m);
        }
    }
}

impl DecisionSection {
    fn validate(&self, out: &mut Problems) {
        check_not_negative(out, "decision.standby_to_block_s", self.standby_to_block_s);
        check_not_negative(out, "decision.gesture_s", self.gesture_s);
        check_not_negative(out, "decision.stay_in_place_s", self.stay_in_place_s);
        check_positive(out, "decision.stale_after_s", self.stale_after_s);
        check_not_negative(out, "decision.hold_down_s", self.hold_down_s);
        out.require(
            (10..=1000).contains(&self.cycle_ms),
            "decision.cycle_ms",
            self.cycle_ms,
            "must be within 10..1000",
        );
    }
}

impl FusionSection {
    fn validate(&self, out: &mut Problems) {
        check_positive(out, "fusion.max_age_s", self.max_age_s);
        check_not_negative(out, "fusion.epsilon", self.epsilon);
        check_not_negative(out, "fusion.max_future_s", self.max_future_s);
        for (k, v) in [
            ("fusion.speed_limit_kmh", self.speed_limit_kmh),
            ("fusion.track_jerk_sd_mps3", self.track_jerk_sd_mps3),
            ("fusion.max_decel_mps2", self.max_decel_mps2),
        ] {
            check_positive(out, k, v);
        }
        out.require(
            self.speed_limit_factor >= 1.0 && self.speed_limit_factor.is_finite(),
            "fusion.speed_limit_factor",
            self.speed_limit_factor,
            "must be at least 1 (the cap is never below the limit)",
        );
        out.require(
            self.cap_percentile > 50.0 && self.cap_percentile <= 100.0,
            "fusion.cap_percentile",
            self.cap_percentile,
            "must be within (50, 100]",
        );
        out.require(
            self.permanence_s >= self.max_age_s,
            "fusion.permanence_s",
            self.permanence_s,
            "must be at least fusion.max_age_s",
        );
    }

    pub fn speed_cap_params(&self) -> crate::speed_cap::SpeedCapParams {
        crate::speed_cap::SpeedCapParams {
            limit_mps: self.speed_limit_kmh / 3.6,
            default_cap_mps: self.max_speed_mps(),
            percentile: self.cap_percentile,
            min_samples: self.cap_min_samples,
        }
    }

    /// The fastest vehicle the worst case allows until the site has learned its own (m/s).
    pub fn max_speed_mps(&self) -> f64 {
        self.speed_limit_kmh / 3.6 * self.speed_limit_factor
    }
}

impl MergeSection {
    fn validate(&self, out: &mut Problems, resolve: impl Fn(&str) -> PathBuf) {
        if let Some(m) = &self.listen {
            out.check(v2x::link::parse_udp_url(m).map(drop), "merge.listen", quoted(m));
        }
        if let Some(r) = &self.replay {
            out.require(resolve(r).is_file(), "merge.replay", quoted(r), "no such file");
        }
    }
}

impl GestureSection {
    fn validate(&self, out: &mut Problems) {
        out.check(self.sink.parse::<SinkSpec>().map(drop), "gesture.sink", quoted(&self.sink));
    }
}

impl PoseSection {
    fn validate(&self, out: &mut Problems) {
        if let Some(u) = &self.listen {
            out.check(v2x::link::parse_udp_url(u).map(drop), "pose.listen", quoted(u));
        }
        check_positive(out, "pose.stale_after_s", self.stale_after_s);
    }
}

impl RobotConfig {
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        Self::from_toml(&v2x::problems::read_text(path)?, path)
    }

    pub fn from_toml(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let mut c: RobotConfig = v2x::problems::parse_toml(text, path)?;
        c.source_path = path.to_owned();
        let mut problems = Problems::default();
        c.validate(&mut problems);
        problems.into_result(path)?;
        Ok(c)
    }

    /// Every section's own checks, then the ones across sections: every problem of the file.
    fn validate(&self, out: &mut Problems) {
        self.obu.validate(out);
        self.map.validate(out);
        self.decision.validate(out);
        self.manoeuvre.validate(out);
        self.fusion.validate(out);
        self.envelope.validate(out);
        self.merge.validate(out, |r| self.resolve(r));
        self.gesture.validate(out);
        self.pose.validate(out);
        self.ros.validate(out);
        self.mqtt.validate(out);
        self.security.validate(out);
        if let Some(i) = &self.record.incidents {
            i.validate("record.incidents", out);
        }
        // Across sections.
        if self.map.road.iter().all(|q| q[0].is_finite() && q[1].is_finite()) {
            out.check(self.road().map(drop), "map.road", format!("{} points", self.map.road.len()));
        }
        if self.mqtt.url.is_some() && self.security.mode != v2x::security::SecurityMode::Off {
            out.push(
                "mqtt.url",
                format!("{:?}", self.mqtt.url.as_deref().unwrap_or_default()),
                "the broker carries bare UPER messages without a TS 103 097 signature; with security.mode on they could not be verified (use the OBU only, or security.mode = \"off\")",
            );
        }
        if self.security.mode == v2x::security::SecurityMode::SignVerify
            && self.obu.framing != v2x::framing::Framing::Gn
        {
            out.push(
                "security.mode",
                "\"sign+verify\"",
                "the robot signs only GN packets it builds (obu.framing = \"gn\"); with btp-b the OBU signs",
            );
        }
        self.validate_ros_wiring(out);
    }

    /// `[ros]` against the gesture sink: one rosbridge, named once.
    fn validate_ros_wiring(&self, out: &mut Problems) {
        let r = &self.ros;
        let sink = self.gesture.sink.parse::<SinkSpec>().ok();
        match (&sink, &r.url) {
            (Some(SinkSpec::Ros), None) => out.push("gesture.sink", "\"ros\"", "needs ros.url"),
            (Some(SinkSpec::Rosbridge { url, .. }), Some(u)) if url != u => out.push(
                "gesture.sink",
                quoted(&self.gesture.sink),
                format!("names another rosbridge than ros.url = \"{u}\""),
            ),
            _ => {}
        }
        let uses_link = r.pose_topic.is_some() || r.merge_topic.is_some() || r.state_topic.is_some();
        if uses_link && r.url.is_none() && !matches!(sink, Some(SinkSpec::Rosbridge { .. })) {
            out.push("ros.url", "absent", "ros topics are configured but no rosbridge is named");
        }
    }

    /// The ROS link to start, if any: `[ros]` and/or a `ws://HOST:PORT/TOPIC` gesture sink.
    pub fn ros_link(&self) -> Option<RosLinkConfig> {
        let r = &self.ros;
        let sink = self.gesture.sink.parse::<SinkSpec>().ok();
        let (url, gesture_topic) = match (sink, &r.url) {
            (Some(SinkSpec::Rosbridge { url, topic }), _) => (url, Some(topic)),
            (Some(SinkSpec::Ros), Some(u)) => (u.clone(), Some(r.gesture_topic.clone())),
            (_, Some(u)) => (u.clone(), None),
            (_, None) => return None,
        };
        let anchor = r.map_anchor.unwrap_or(self.map.robot);
        Some(RosLinkConfig {
            url,
            gesture_topic,
            state_topic: r.state_topic.clone(),
            state_every: Duration::from_secs_f64(1.0 / r.state_rate_hz),
            inputs: InputDecoder {
                pose: r.pose_topic.clone().map(|t| (t, r.pose_type)),
                pose_frame: r.pose_frame.clone(),
                anchor: LocalFrame::new(anchor[0], anchor[1]),
                x_heading_deg: r.map_x_heading_deg,
                merge: r.merge_topic.clone().map(|t| (t, r.merge_type)),
            },
        })
    }

    pub fn resolve(&self, value: &str) -> PathBuf {
        let v = Path::new(value);
        if v.is_absolute() {
            v.to_owned()
        } else {
            self.source_path.parent().unwrap_or(Path::new(".")).join(v)
        }
    }

    /// The local frame: centred on the robot's standby position.
    pub fn frame(&self) -> LocalFrame {
        LocalFrame::new(self.map.robot[0], self.map.robot[1])
    }

    pub fn road(&self) -> Result<RoadLine, String> {
        let f = self.frame();
        RoadLine::new(self.map.road.iter().map(|q| f.to_local(q[0], q[1])).collect())
    }

    /// What fusion gates and times with.
    pub fn fusion_params(&self) -> FusionParams {
        let f = &self.fusion;
        let cap = f.max_speed_mps();
        FusionParams {
            max_age: Duration::from_secs_f64(f.max_age_s),
            permanence: Duration::from_secs_f64(f.permanence_s.max(f.max_age_s)),
            open_ends: f.open_ends,
            epsilon: f.epsilon,
            speed_scale_s: f.speed_scale_s,
            threat: ThreatModel {
                unknown_speed_mps: cap,
                max_speed_mps: cap,
                classes: self.envelope.classes(),
                lane_cap_mps: None,
                max_decel_mps2: f.max_decel_mps2,
            },
            // The prior of a track without a bounded speed spans the cap.
            track: TrackParams {
                jerk_sd_mps3: f.track_jerk_sd_mps3,
                initial_accel_sd_mps2: self.envelope.classes()[ThreatClass::Unknown as usize].max_accel_mps2 / 2.0,
                initial_speed_sd_mps: cap,
            },
        }
    }

    /// When a received message is fresh enough to use.
    pub fn freshness(&self) -> Freshness {
        Freshness {
            max_age: Duration::from_secs_f64(self.fusion.max_age_s),
            max_future: Duration::from_secs_f64(self.fusion.max_future_s),
        }
    }

    /// The site's manoeuvres, with the near lane's direction from where the robot stands.
    pub fn manoeuvres(&self) -> Result<crate::manoeuvre::Manoeuvres, String> {
        let lateral = self.road()?.project(0.0, 0.0).lateral_m;
        Ok(crate::manoeuvre::Manoeuvres::new(self.manoeuvre.clone(), lateral))
    }

    pub fn placement(&self) -> crate::manoeuvre::PlacementParams {
        let d = &self.decision;
        crate::manoeuvre::PlacementParams {
            standby_to_block_s: d.standby_to_block_s,
            gesture_s: d.gesture_s,
            stay_in_place_s: d.stay_in_place_s,
        }
    }

    /// The longest horizon a request can have here: the most demanding manoeuvre from standby
    /// (what the broker's tiles and `moderator check`'s ranges are sized for).
    pub fn longest_horizon_s(&self) -> f64 {
        let clearing =
            crate::manoeuvre::Manoeuvre::ALL.iter().map(|&m| self.manoeuvre.clearing_s(m)).fold(0.0, f64::max);
        clearing + self.decision.standby_to_block_s + self.decision.gesture_s
    }

    /// Per approach to the zone (+1: before it, traffic along the road line's direction; −1
    /// after it): the range beyond the zone's edge that the horizon and the envelope need
    /// perceived — the cap × the longest horizon (in place) of a manoeuvre that crosses that
    /// direction — and that horizon.
    pub fn approach_needs(&self) -> Result<[(i8, f64, f64); 2], String> {
        let m = self.manoeuvres()?;
        let cap = self.fusion.max_speed_mps();
        let need = |dir: f64| {
            let h = crate::manoeuvre::Manoeuvre::ALL
                .iter()
                .map(|&k| m.area(Some(k)))
                .chain(std::iter::once(m.area(None)))
                .filter(|a| a.directions.includes(Some(dir)))
                .map(|a| a.clearing_s + self.decision.gesture_s)
                .fold(0.0, f64::max);
            (h * cap, h)
        };
        let (b, a) = (need(1.0), need(-1.0));
        Ok([(1, b.0, b.1), (-1, a.0, a.1)])
    }

    /// What the `[[map.poles]]` state they perceive on each approach (None: no poles listed).
    pub fn stated_coverage(&self) -> Result<Option<[crate::world::ApproachCoverage; 2]>, String> {
        if self.map.poles.is_empty() {
            return Ok(None);
        }
        let road = self.road()?;
        let frame = self.frame();
        let on = road.project(0.0, 0.0);
        let zod = crate::world::ZoneOfDanger::around(on.along_m, self.map.zod_length_m);
        let projector = crate::projection::Projector { frame, road: road.clone() };
        let mut world = crate::world::World::default();
        let now = std::time::Instant::now();
        let mut stretches = Vec::new();
        for (i, p) in self.map.poles.iter().enumerate() {
            let (e, n) = frame.to_local(p.position[0], p.position[1]);
            let s = road.project(e, n).along_m;
            let (d_e, d_n) = {
                let (e0, n0) = road.point_at(s - 1.0);
                let (e1, n1) = road.point_at(s + 1.0);
                (e1 - e0, n1 - n0)
            };
            let cpm = v2x::cpm::Cpm {
                station_id: i as u32,
                reference_time: v2x::TimestampIts::from_unix_ms(0),
                reference_position: v2x::GeoPosition::new(p.position[0], p.position[1]),
                sensors: crate::projection::Projector::along_road_sensors(p.range_m, d_n.atan2(d_e).to_degrees()),
                objects: Vec::new(),
                total_objects: 0,
                segment: None,
                originating_rsu: true,
            };
            projector.coverage(&cpm, &mut stretches);
            world.update_coverage(i as u32, now, &stretches);
        }
        Ok(Some(world.approach_coverage(now, &self.fusion_params(), &zod)))
    }

    pub fn decision_config(&self) -> DecisionConfig {
        DecisionConfig {
            hold_down: Duration::from_secs_f64(self.decision.hold_down_s),
            stale_after: Duration::from_secs_f64(self.decision.stale_after_s),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) const MINIMAL: &str = r#"
station_id = 4242
[obu]
listen = "udp://127.0.0.1:4401"
send = "udp://127.0.0.1:4400"
[map]
robot = [52.2670, 10.5210]
road = [[52.2672, 10.5180], [52.2672, 10.5240]]
"#;

    #[test]
    fn defaults_follow_the_seed_paper() {
        let c = RobotConfig::from_toml(MINIMAL, Path::new("robot.toml")).unwrap();
        assert_eq!((c.map.zod_length_m, c.map.zod_width_m, c.decision.standby_to_block_s), (50.0, 50.0, 3.0));
        let road = c.road().unwrap();
        let on = road.project(0.0, 0.0);
        assert!((on.lateral_m + 22.2).abs() < 0.5, "robot ~22 m south of the road: {}", on.lateral_m);
    }

    #[test]
    fn errors_name_key_and_file() {
        for (text, key) in [
            (MINIMAL.replace("station_id = 4242", "station_id = 4242\nspeed = 3"), "speed"),
            (MINIMAL.replace("udp://127.0.0.1:4400", "tcp://x:1"), "obu.send"),
            (
                MINIMAL.replace("road = [[52.2672, 10.5180], [52.2672, 10.5240]]", "road = [[52.2672, 10.5180]]"),
                "map.road",
            ),
            (MINIMAL.replace("robot = [52.2670, 10.5210]", "robot = [95.0, 10.5210]"), "map.robot"),
            (format!("{MINIMAL}[gesture]\nsink = \"mqtt://x\"\n"), "gesture.sink"),
            (format!("{MINIMAL}[decision]\ngesture_s = -1.0\n"), "decision.gesture_s"),
            (format!("{MINIMAL}[manoeuvre]\nleft_turn_s = 0.0\n"), "manoeuvre.left_turn_s"),
        ] {
            let e = RobotConfig::from_toml(&text, Path::new("robot.toml")).unwrap_err().to_string();
            assert!(e.contains(key) && e.contains("robot.toml"), "{key}: {e}");
        }
    }
}
