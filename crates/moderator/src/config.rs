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
use crate::world::{Freshness, FusionParams, ThreatModel};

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
    #[serde(default)]
    pub fusion: FusionSection,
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
}
fn default_zod_side_m() -> f64 {
    50.0
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DecisionSection {
    /// τ_th: the time the robot needs to reach the lane centre and raise the STOP sign.
    pub tau_th_s: f64,
    pub hold_down_s: f64,
    /// No CPM for longer than this while a merge is signalled = fail-safe STOP.
    pub stale_after_s: f64,
    pub cycle_ms: u64,
}
impl Default for DecisionSection {
    fn default() -> Self {
        Self { tau_th_s: 5.0, hold_down_s: 0.5, stale_after_s: 1.0, cycle_ms: 100 }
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
    /// The fastest pedestrian or cyclist (m/s): e-bikes included.
    pub max_speed_vru_mps: f64,
    /// The acceleration a vehicle moving towards the zone may add, up to the cap (m/s²).
    pub max_accel_mps2: f64,
    /// The same for pedestrians and cyclists (CPM class / CAM station type).
    pub max_accel_vru_mps2: f64,
    /// The power per mass a four-wheeled vehicle uses at most (W/kg): at speed v its
    /// acceleration is at most this / v. Drivers do not floor a car at speed: observed maximum
    /// accelerations fall with speed (Bokare & Maurya, Transp. Res. Procedia 25, 2017); 40 W/kg
    /// keeps the full `max_accel_mps2` up to 13 m/s and allows 2 m/s² at 20 m/s. `inf` = no
    /// power bound (a site with sports-car traffic; TOML writes it `inf`).
    pub max_specific_power_w_per_kg: f64,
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
            max_speed_vru_mps: 12.0,
            max_accel_mps2: 3.0,
            max_accel_vru_mps2: 1.0,
            max_specific_power_w_per_kg: 40.0,
            max_decel_mps2: 10.0,
            permanence_s: 6.0,
            track_jerk_sd_mps3: 1.0,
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
    }
}

impl DecisionSection {
    fn validate(&self, out: &mut Problems) {
        check_positive(out, "decision.tau_th_s", self.tau_th_s);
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
        for (k, v) in [
            ("fusion.max_future_s", self.max_future_s),
            ("fusion.max_accel_mps2", self.max_accel_mps2),
            ("fusion.max_accel_vru_mps2", self.max_accel_vru_mps2),
        ] {
            check_not_negative(out, k, v);
        }
        for (k, v) in [
            ("fusion.speed_limit_kmh", self.speed_limit_kmh),
            ("fusion.max_speed_vru_mps", self.max_speed_vru_mps),
            ("fusion.track_jerk_sd_mps3", self.track_jerk_sd_mps3),
            ("fusion.max_decel_mps2", self.max_decel_mps2),
        ] {
            check_positive(out, k, v);
        }
        out.require(
            self.max_specific_power_w_per_kg > 0.0,
            "fusion.max_specific_power_w_per_kg",
            self.max_specific_power_w_per_kg,
            "must be positive (inf = no power bound)",
        );
        out.require(
            self.speed_limit_factor >= 1.0 && self.speed_limit_factor.is_finite(),
            "fusion.speed_limit_factor",
            self.speed_limit_factor,
            "must be at least 1 (the cap is never below the limit)",
        );
        out.require(
            self.permanence_s >= self.max_age_s,
            "fusion.permanence_s",
            self.permanence_s,
            "must be at least fusion.max_age_s",
        );
    }

    /// The fastest vehicle the worst case allows (m/s).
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
        self.fusion.validate(out);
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
            epsilon: f.epsilon,
            speed_scale_s: f.speed_scale_s,
            threat: ThreatModel {
                unknown_speed_mps: cap,
                max_speed_mps: cap,
                max_speed_vru_mps: f.max_speed_vru_mps,
                max_accel_mps2: f.max_accel_mps2,
                max_accel_vru_mps2: f.max_accel_vru_mps2,
                max_specific_power_w_per_kg: f.max_specific_power_w_per_kg,
                max_decel_mps2: f.max_decel_mps2,
            },
            // The prior of a track without a bounded speed spans the cap.
            track: TrackParams {
                jerk_sd_mps3: f.track_jerk_sd_mps3,
                initial_accel_sd_mps2: f.max_accel_mps2 / 2.0,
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

    pub fn decision_config(&self) -> DecisionConfig {
        DecisionConfig {
            tau_th: Duration::from_secs_f64(self.decision.tau_th_s),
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
        assert_eq!((c.map.zod_length_m, c.map.zod_width_m, c.decision.tau_th_s), (50.0, 50.0, 5.0));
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
            (format!("{MINIMAL}[decision]\ntau_th_s = -1.0\n"), "decision.tau_th_s"),
        ] {
            let e = RobotConfig::from_toml(&text, Path::new("robot.toml")).unwrap_err().to_string();
            assert!(e.contains(key) && e.contains("robot.toml"), "{key}: {e}");
        }
    }
}
