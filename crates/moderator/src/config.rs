//! The robot's config (`configs/robot.toml`): one loader, `deny_unknown_fields`, and errors
//! that name the file, the key and the value.

use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;

use crate::decision::DecisionConfig;
use crate::geo::{LocalFrame, RoadLine};
use crate::gesture::SinkSpec;
use crate::ros::{InputDecoder, RosLinkConfig, RosSection};
use crate::world::{Freshness, FusionParams, ThreatModel};

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("config {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("config {path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("config {path}: key `{key}` = {value}: {why}")]
    Invalid { path: PathBuf, key: String, value: String, why: String },
}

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
    #[serde(skip)]
    pub source_path: PathBuf,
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
    #[serde(default = "d_zod")]
    pub zod_length_m: f64,
    #[serde(default = "d_zod")]
    pub zod_width_m: f64,
}
fn d_zod() -> f64 {
    50.0
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DecisionSection {
    /// τ_th: the time the robot needs to reach the lane centre and raise the STOP sign.
    #[serde(default = "d_tau")]
    pub tau_th_s: f64,
    #[serde(default = "d_hold")]
    pub hold_down_s: f64,
    /// No CPM for longer than this while a merge is signalled = fail-safe STOP.
    #[serde(default = "d_stale")]
    pub stale_after_s: f64,
    #[serde(default = "d_cycle")]
    pub cycle_ms: u64,
}
fn d_tau() -> f64 {
    5.0
}
fn d_hold() -> f64 {
    0.5
}
fn d_stale() -> f64 {
    1.0
}
fn d_cycle() -> u64 {
    100
}
impl Default for DecisionSection {
    fn default() -> Self {
        toml::from_str("").expect("defaults")
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FusionSection {
    /// ε: minimum distance in (x, v·speed_scale) between a camera object and every V2X object.
    #[serde(default = "d_eps")]
    pub epsilon: f64,
    /// Metres per m/s when mixing position and speed differences.
    #[serde(default = "d_one")]
    pub speed_scale_s: f64,
    /// Objects measured longer ago than this are forgotten; messages older than this on
    /// arrival are refused (counted).
    #[serde(default = "d_age")]
    pub max_age_s: f64,
    /// Messages measured later than the receive time by more than this are refused (clock
    /// error; counted).
    #[serde(default = "d_future")]
    pub max_future_s: f64,
    /// Worst-case ZoD timing: the speed assumed towards the zone for an object whose speed is
    /// unknown (the fastest traffic the site expects), and the acceleration a vehicle moving
    /// towards the zone may add.
    #[serde(default = "d_unknown_speed")]
    pub unknown_speed_mps: f64,
    #[serde(default = "d_max_accel")]
    pub max_accel_mps2: f64,
    /// The same for pedestrians and cyclists (CPM class / CAM station type).
    #[serde(default = "d_max_accel_vru")]
    pub max_accel_vru_mps2: f64,
}
fn d_max_accel_vru() -> f64 {
    1.0
}
fn d_future() -> f64 {
    0.25
}
fn d_unknown_speed() -> f64 {
    30.0
}
fn d_max_accel() -> f64 {
    3.0
}
fn d_eps() -> f64 {
    5.0
}
fn d_one() -> f64 {
    1.0
}
fn d_age() -> f64 {
    1.5
}
impl Default for FusionSection {
    fn default() -> Self {
        toml::from_str("").expect("defaults")
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MergeSection {
    /// UDP/JSON merge signal input, `udp://HOST:PORT` (datagrams `{"merge": true}`).
    #[serde(default)]
    pub listen: Option<String>,
    /// Or a replay file: JSON lines `{"t_s": 3.0, "merge": true}` relative to start.
    #[serde(default)]
    pub replay: Option<String>,
    /// A merge signal lasts this long after its last `true` datagram.
    #[serde(default = "d_hold")]
    pub hold_s: f64,
}
impl Default for MergeSection {
    fn default() -> Self {
        toml::from_str("").expect("defaults")
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GestureSection {
    /// `log`, `udp://HOST:PORT` or `ws://HOST:PORT/TOPIC` (rosbridge v2).
    #[serde(default = "d_log")]
    pub sink: String,
}
fn d_log() -> String {
    "log".into()
}
impl Default for GestureSection {
    fn default() -> Self {
        toml::from_str("").expect("defaults")
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RepeaterSection {
    #[serde(default = "d_true")]
    pub enabled: bool,
    #[serde(default = "d_min_interval")]
    pub min_interval_ms: u64,
    #[serde(default = "d_hops")]
    pub hop_limit: u8,
    /// A DENM without a GeoBroadcast area is repeated only while its event is this close.
    #[serde(default = "d_relevance")]
    pub relevance_m: f64,
    /// A GeoBroadcast is repeated while the robot is inside its area or this close to it.
    #[serde(default = "d_near_area")]
    pub near_area_m: f64,
}
fn d_relevance() -> f64 {
    2_000.0
}
fn d_near_area() -> f64 {
    200.0
}
fn d_true() -> bool {
    true
}
fn d_min_interval() -> u64 {
    100
}
fn d_hops() -> u8 {
    1
}
impl Default for RepeaterSection {
    fn default() -> Self {
        toml::from_str("").expect("defaults")
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CamSection {
    #[serde(default = "d_true")]
    pub enabled: bool,
}
impl Default for CamSection {
    fn default() -> Self {
        toml::from_str("").expect("defaults")
    }
}

#[derive(Debug, Clone, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct LogSection {
    /// JSON lines, one per cycle; `-` = stdout; absent = no log file.
    #[serde(default)]
    pub path: Option<String>,
}

/// `[pose]`: the robot's localisation as UDP/JSON datagrams (see `pose.rs`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseSection {
    /// `udp://HOST:PORT`; absent = the standby point `map.robot` is where the robot is.
    #[serde(default)]
    pub listen: Option<String>,
    /// A pose older than this is not used (the standby point is, and health says so).
    #[serde(default = "d_stale")]
    pub stale_after_s: f64,
}
impl Default for PoseSection {
    fn default() -> Self {
        toml::from_str("").expect("defaults")
    }
}

#[derive(Debug, Clone, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct TelemetrySection {
    /// Health and Prometheus metrics, e.g. "127.0.0.1:9101"; absent = none.
    #[serde(default)]
    pub listen: Option<String>,
}

fn invalid(path: &Path, key: &str, value: impl std::fmt::Display, why: impl Into<String>) -> ConfigError {
    ConfigError::Invalid { path: path.to_owned(), key: key.into(), value: value.to_string(), why: why.into() }
}

impl RobotConfig {
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read { path: path.to_owned(), source })?;
        Self::from_toml(&text, path)
    }

    pub fn from_toml(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let mut c: RobotConfig = toml::from_str(text).map_err(|e| ConfigError::Parse { path: path.to_owned(), message: e.to_string() })?;
        c.source_path = path.to_owned();
        c.validate()?;
        Ok(c)
    }

    fn validate(&self) -> Result<(), ConfigError> {
        let p = &self.source_path;
        for (k, v) in [("obu.listen", &self.obu.listen), ("obu.send", &self.obu.send)] {
            v2x::link::parse_obu_url(v).map_err(|why| invalid(p, k, format!("\"{v}\""), why))?;
        }
        if let Some((key, value, why)) = self.mqtt.problems().into_iter().next() {
            return Err(invalid(p, key, value, why));
        }
        if self.mqtt.url.is_some() && self.security.mode != v2x::security::SecurityMode::Off {
            return Err(invalid(
                p,
                "mqtt.url",
                format!("{:?}", self.mqtt.url.as_deref().unwrap_or_default()),
                "the broker carries bare UPER messages without a TS 103 097 signature; with security.mode on they could not be verified (use the OBU only, or security.mode = \"off\")",
            ));
        }
        if let Some((key, why)) = self.security.problems().into_iter().next() {
            return Err(invalid(p, key, "absent", why));
        }
        if self.security.mode == v2x::security::SecurityMode::SignVerify && self.obu.framing != v2x::framing::Framing::Gn {
            return Err(invalid(p, "security.mode", "\"sign+verify\"", "the robot signs only GN packets it builds (obu.framing = \"gn\"); with btp-b the OBU signs"));
        }
        if let Ok(send) = v2x::link::parse_obu_url(&self.obu.send) {
            v2x::link::check_framing(&send, self.obu.framing).map_err(|why| invalid(p, "obu.framing", format!("{:?}", self.obu.framing), why))?;
        }
        let ll = |k: &str, v: [f64; 2]| -> Result<(), ConfigError> {
            if v[0].abs() > 90.0 || v[1].abs() > 180.0 || !v[0].is_finite() || !v[1].is_finite() {
                return Err(invalid(p, k, format!("{v:?}"), "not a [lat, lon] in degrees"));
            }
            Ok(())
        };
        ll("map.robot", self.map.robot)?;
        for (i, q) in self.map.road.iter().enumerate() {
            ll(&format!("map.road[{i}]"), *q)?;
        }
        self.road().map_err(|why| invalid(p, "map.road", format!("{} points", self.map.road.len()), why))?;
        for (k, v) in [("map.zod_length_m", self.map.zod_length_m), ("map.zod_width_m", self.map.zod_width_m), ("decision.tau_th_s", self.decision.tau_th_s), ("decision.stale_after_s", self.decision.stale_after_s), ("fusion.max_age_s", self.fusion.max_age_s)] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(invalid(p, k, v, "must be positive"));
            }
        }
        if self.decision.hold_down_s < 0.0 {
            return Err(invalid(p, "decision.hold_down_s", self.decision.hold_down_s, "must not be negative"));
        }
        if !(10..=1000).contains(&self.decision.cycle_ms) {
            return Err(invalid(p, "decision.cycle_ms", self.decision.cycle_ms, "must be within 10..1000"));
        }
        for (k, v) in [("fusion.max_future_s", self.fusion.max_future_s), ("fusion.unknown_speed_mps", self.fusion.unknown_speed_mps), ("fusion.max_accel_mps2", self.fusion.max_accel_mps2), ("fusion.max_accel_vru_mps2", self.fusion.max_accel_vru_mps2)] {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(invalid(p, k, v, "must not be negative"));
            }
        }
        if self.fusion.epsilon < 0.0 {
            return Err(invalid(p, "fusion.epsilon", self.fusion.epsilon, "must not be negative"));
        }
        if let Some(u) = &self.pose.listen {
            v2x::link::parse_udp_url(u).map_err(|why| invalid(p, "pose.listen", format!("\"{u}\""), why))?;
        }
        if !(self.pose.stale_after_s > 0.0) {
            return Err(invalid(p, "pose.stale_after_s", self.pose.stale_after_s, "must be positive"));
        }
        if let Some(m) = &self.merge.listen {
            v2x::link::parse_udp_url(m).map_err(|why| invalid(p, "merge.listen", format!("\"{m}\""), why))?;
        }
        if let Some(r) = &self.merge.replay {
            if !self.resolve(r).is_file() {
                return Err(invalid(p, "merge.replay", format!("\"{r}\""), "no such file"));
            }
        }
        self.gesture.sink.parse::<SinkSpec>().map_err(|why| invalid(p, "gesture.sink", format!("\"{}\"", self.gesture.sink), why))?;
        self.validate_ros()?;
        Ok(())
    }

    fn validate_ros(&self) -> Result<(), ConfigError> {
        let p = &self.source_path;
        let r = &self.ros;
        if let Some(u) = &r.url {
            let ok = u.strip_prefix("ws://").is_some_and(|h| !h.is_empty() && !h.contains('/'));
            if !ok {
                return Err(invalid(p, "ros.url", format!("\"{u}\""), "is ws://HOST:PORT (rosbridge_websocket)"));
            }
        }
        let sink = self.gesture.sink.parse::<SinkSpec>().ok();
        match (&sink, &r.url) {
            (Some(SinkSpec::Ros), None) => return Err(invalid(p, "gesture.sink", "\"ros\"", "needs ros.url")),
            (Some(SinkSpec::Rosbridge { url, .. }), Some(u)) if url != u => {
                return Err(invalid(p, "gesture.sink", format!("\"{}\"", self.gesture.sink), format!("names another rosbridge than ros.url = \"{u}\"")))
            }
            _ => {}
        }
        let uses_link = r.pose_topic.is_some() || r.merge_topic.is_some() || r.state_topic.is_some();
        if uses_link && r.url.is_none() && !matches!(sink, Some(SinkSpec::Rosbridge { .. })) {
            return Err(invalid(p, "ros.url", "absent", "ros topics are configured but no rosbridge is named"));
        }
        for (k, t) in [("ros.gesture_topic", Some(&r.gesture_topic)), ("ros.state_topic", r.state_topic.as_ref()), ("ros.pose_topic", r.pose_topic.as_ref()), ("ros.merge_topic", r.merge_topic.as_ref())] {
            if let Some(t) = t {
                if !t.starts_with('/') || t.len() < 2 || t.contains(char::is_whitespace) {
                    return Err(invalid(p, k, format!("\"{t}\""), "a ROS topic name starts with / and has no spaces"));
                }
            }
        }
        if !(r.state_rate_hz > 0.0 && r.state_rate_hz <= 50.0) {
            return Err(invalid(p, "ros.state_rate_hz", r.state_rate_hz, "must be within (0, 50]"));
        }
        if let Some(a) = r.map_anchor {
            if a[0].abs() > 90.0 || a[1].abs() > 180.0 || !a[0].is_finite() || !a[1].is_finite() {
                return Err(invalid(p, "ros.map_anchor", format!("{a:?}"), "not a [lat, lon] in degrees"));
            }
        }
        if !r.map_x_heading_deg.is_finite() {
            return Err(invalid(p, "ros.map_x_heading_deg", r.map_x_heading_deg, "must be a finite number"));
        }
        Ok(())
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
        FusionParams {
            max_age: Duration::from_secs_f64(self.fusion.max_age_s),
            epsilon: self.fusion.epsilon,
            speed_scale_s: self.fusion.speed_scale_s,
            threat: ThreatModel { unknown_speed_mps: self.fusion.unknown_speed_mps, max_accel_mps2: self.fusion.max_accel_mps2, max_accel_vru_mps2: self.fusion.max_accel_vru_mps2 },
        }
    }

    /// When a received message is fresh enough to use.
    pub fn freshness(&self) -> Freshness {
        Freshness { max_age: Duration::from_secs_f64(self.fusion.max_age_s), max_future: Duration::from_secs_f64(self.fusion.max_future_s) }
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
            (MINIMAL.replace("road = [[52.2672, 10.5180], [52.2672, 10.5240]]", "road = [[52.2672, 10.5180]]"), "map.road"),
            (MINIMAL.replace("robot = [52.2670, 10.5210]", "robot = [95.0, 10.5210]"), "map.robot"),
            (format!("{MINIMAL}[gesture]\nsink = \"mqtt://x\"\n"), "gesture.sink"),
            (format!("{MINIMAL}[decision]\ntau_th_s = -1.0\n"), "decision.tau_th_s"),
        ] {
            let e = RobotConfig::from_toml(&text, Path::new("robot.toml")).unwrap_err().to_string();
            assert!(e.contains(key) && e.contains("robot.toml"), "{key}: {e}");
        }
    }
}
