//! The one config loader: TOML into plain serde structs (`deny_unknown_fields`, explicit
//! defaults), then [`Config::validate`] checks everything that can be checked before a frame is
//! read. Every error names the file, the key and the value at fault.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::assets;
use crate::calibration::Calibration;
use crate::types::class_id_by_name;

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("config {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("config {path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("config {path}: key `{key}` = {value}: {why}")]
    Invalid { path: PathBuf, key: String, value: String, why: String },
}

fn invalid(path: &Path, key: impl Into<String>, value: impl std::fmt::Display, why: impl Into<String>) -> ConfigError {
    ConfigError::Invalid { path: path.to_owned(), key: key.into(), value: value.to_string(), why: why.into() }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Where `${assets}` points; see [`crate::assets`].
    #[serde(default)]
    pub assets_dir: Option<String>,
    #[serde(default)]
    pub runtime: RuntimeConfig,
    pub model: ModelConfig,
    #[serde(default)]
    pub tracker: TrackerConfig,
    #[serde(default)]
    pub geometry: GeometryConfig,
    pub pole: PoleConfig,
    #[serde(default)]
    pub cpm: CpmConfig,
    #[serde(default)]
    pub obu: ObuConfig,
    #[serde(rename = "camera")]
    pub cameras: Vec<CameraConfig>,
    #[serde(default)]
    pub telemetry: TelemetryConfig,
    /// The robot's own unit: a gate ROI whose occupancy becomes the moderator's merge signal.
    #[serde(default)]
    pub merge: Option<MergeOutputConfig>,

    /// Filled in by [`Config::load`]: where the file was and what `${assets}` became.
    #[serde(skip)]
    pub source_path: PathBuf,
    #[serde(skip)]
    pub assets_root: PathBuf,
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RuntimeConfig {
    /// Path of `libonnxruntime.so.*`; else `ORT_DYLIB_PATH`.
    #[serde(default)]
    pub onnxruntime_library: Option<String>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    #[serde(default = "default_model_path")]
    pub path: String,
    /// Largest input width/height for models with dynamic H/W; the ROI is scaled to fit, never
    /// up, and rounded up to the model stride.
    #[serde(default = "default_max_input")]
    pub max_input_width: u32,
    #[serde(default = "default_max_input")]
    pub max_input_height: u32,
    /// Feed an ROI-shaped input (false: letterbox the ROI into a square max_input_width²).
    #[serde(default = "default_true")]
    pub roi_shaped_input: bool,
    #[serde(default = "default_confidence")]
    pub confidence: f32,
    #[serde(default = "default_iou")]
    pub nms_iou: f32,
    #[serde(default = "default_classes")]
    pub classes: Vec<String>,
    /// In order of preference: "tensorrt", "cuda", "cpu".
    #[serde(default = "default_providers")]
    pub execution_providers: Vec<String>,
    #[serde(default)]
    pub tensorrt_engine_cache: Option<String>,
    #[serde(default = "default_true")]
    pub tensorrt_fp16: bool,
    #[serde(default = "default_one")]
    pub intra_threads: usize,
}

fn default_model_path() -> String {
    format!("{}/models/yolov8n-coco-fp32-dynamic.onnx", assets::ASSETS_VAR)
}
fn default_max_input() -> u32 {
    640
}
fn default_true() -> bool {
    true
}
fn default_confidence() -> f32 {
    0.25
}
fn default_iou() -> f32 {
    0.45
}
fn default_classes() -> Vec<String> {
    ["person", "bicycle", "car", "motorcycle", "bus", "truck"].iter().map(|s| s.to_string()).collect()
}
fn default_providers() -> Vec<String> {
    vec!["tensorrt".into(), "cuda".into(), "cpu".into()]
}
fn default_one() -> usize {
    1
}

impl Default for ModelConfig {
    fn default() -> Self {
        toml::from_str("").expect("model defaults")
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackerConfig {
    /// Detections at or above this score open and extend tracks (ByteTrack first stage).
    #[serde(default = "d_high")]
    pub high_threshold: f32,
    /// Detections between low and high only extend existing tracks (second stage).
    #[serde(default = "d_low")]
    pub low_threshold: f32,
    /// Minimum IoU between a predicted track box and a detection to associate them.
    #[serde(default = "d_match_iou")]
    pub match_iou: f32,
    /// Matches needed before a track is reported (birth).
    #[serde(default = "d_min_hits")]
    pub min_hits: u32,
    /// Frames a track may coast without a detection before it dies.
    #[serde(default = "d_max_lost")]
    pub max_lost_frames: u32,
}
fn d_high() -> f32 {
    0.45
}
fn d_low() -> f32 {
    0.1
}
fn d_match_iou() -> f32 {
    0.2
}
fn d_min_hits() -> u32 {
    3
}
fn d_max_lost() -> u32 {
    30
}
impl Default for TrackerConfig {
    fn default() -> Self {
        toml::from_str("").expect("tracker defaults")
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeometryConfig {
    /// |v| above this is "moving" (seed paper: 3 m/s).
    #[serde(default = "d_moving")]
    pub moving_threshold_mps: f64,
    /// Minimum time between the observations the three-point speed uses. 0 = consecutive
    /// frames, the seed paper's rule exactly.
    #[serde(default)]
    pub speed_sample_interval_ms: u64,
}
fn d_moving() -> f64 {
    3.0
}
impl Default for GeometryConfig {
    fn default() -> Self {
        toml::from_str("").expect("geometry defaults")
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoleConfig {
    pub lat_deg: f64,
    pub lon_deg: f64,
    #[serde(default)]
    pub altitude_m: Option<f64>,
    /// 95 % horizontal position confidence of the surveyed pole position.
    #[serde(default = "d_pos_conf")]
    pub position_confidence_m: f64,
    pub station_id: u32,
}
fn d_pos_conf() -> f64 {
    0.5
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CpmConfig {
    #[serde(default = "d_rate")]
    pub rate_hz: f64,
    /// Objects whose last observation is older than this are left out of the CPM.
    #[serde(default = "d_max_age")]
    pub max_object_age_ms: u64,
    /// Split a cycle's objects over several CPMs above this size (ITS-G5 MTU minus GN/BTP).
    #[serde(default = "d_max_bytes")]
    pub max_message_bytes: usize,
    #[serde(default)]
    pub encoding: v2x::cpm::CpmEncoding,
    /// Only moving objects (|v| > threshold) and objects without a speed yet are sent when
    /// false; parked cars are kept out of the CPM.
    #[serde(default = "default_true")]
    pub include_stationary: bool,
}
fn d_rate() -> f64 {
    5.0
}
fn d_max_age() -> u64 {
    500
}
fn d_max_bytes() -> usize {
    1_100
}
impl Default for CpmConfig {
    fn default() -> Self {
        toml::from_str("").expect("cpm defaults")
    }
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObuConfig {
    /// `udp://HOST:PORT` of the OBU; no CPMs are sent when absent.
    #[serde(default)]
    pub url: Option<String>,
    #[serde(default)]
    pub framing: v2x::framing::Framing,
    #[serde(default)]
    pub pcap: Option<String>,
}

/// `[telemetry]`: health and Prometheus metrics over HTTP on a local address.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TelemetryConfig {
    /// e.g. "127.0.0.1:9100"; absent = no endpoint.
    #[serde(default)]
    pub listen: Option<String>,
    /// No frame for longer than this = health degraded (ms).
    #[serde(default = "d_stale_ms")]
    pub stale_after_ms: u64,
}
fn d_stale_ms() -> u64 {
    1_000
}

/// `[merge]`: when polecam runs on the robot's head camera, a vehicle or cyclist inside the
/// gate ROI is a local road user about to merge; the moderator gets `{"merge": true}`
/// datagrams at `rate_hz` while one is there.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MergeOutputConfig {
    pub camera: String,
    pub gate: RoiConfig,
    pub url: String,
    #[serde(default = "d_merge_rate")]
    pub rate_hz: f64,
    #[serde(default = "d_merge_classes")]
    pub classes: Vec<String>,
}
fn d_merge_rate() -> f64 {
    10.0
}
fn d_merge_classes() -> Vec<String> {
    ["bicycle", "car", "motorcycle", "bus", "truck"].iter().map(|s| s.to_string()).collect()
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub name: String,
    pub sensor_id: u8,
    /// Direction along the road the camera looks, degrees clockwise from North.
    pub heading_deg: f64,
    /// Horizontal field of view of the colour stream (D455 colour: 90°).
    #[serde(default = "d_hfov")]
    pub hfov_deg: f64,
    pub calibration: String,
    pub source: SourceConfig,
    pub roi: RoiConfig,
    /// Frames waiting between capture and inference; the oldest is dropped when full.
    #[serde(default = "d_queue")]
    pub queue_capacity: usize,
}
fn d_hfov() -> f64 {
    90.0
}
fn d_queue() -> usize {
    2
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, tag = "kind", rename_all = "lowercase")]
pub enum SourceConfig {
    File {
        path: String,
        /// Play at the file's own frame rate (live-like); false = as fast as possible.
        #[serde(default = "default_true")]
        realtime: bool,
        #[serde(default, rename = "loop")]
        looping: bool,
    },
    V4l2 {
        device: String,
        #[serde(default = "d_w")]
        width: u32,
        #[serde(default = "d_h")]
        height: u32,
        #[serde(default = "d_fps")]
        fps: f64,
        #[serde(default = "d_fourcc")]
        fourcc: String,
    },
    Gstreamer {
        pipeline: String,
    },
    Images {
        dir: String,
        #[serde(default = "d_images_fps")]
        fps: f64,
        #[serde(default)]
        realtime: bool,
    },
    #[cfg(feature = "realsense")]
    Realsense {
        serial: String,
    },
}
fn d_w() -> u32 {
    1280
}
fn d_h() -> u32 {
    720
}
fn d_fps() -> f64 {
    30.0
}
fn d_fourcc() -> String {
    "YUYV".into()
}
fn d_images_fps() -> f64 {
    10.0
}

#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RoiConfig {
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
    /// Optional polygon (full-frame pixels); pixels of the rectangle outside it are blanked.
    #[serde(default)]
    pub polygon: Vec<[f32; 2]>,
}

impl Config {
    /// Reads, parses and validates a config file.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read { path: path.to_owned(), source })?;
        Self::from_toml(&text, path)
    }

    /// Parses TOML text as if read from `path` (used by tests and `check`).
    pub fn from_toml(text: &str, path: &Path) -> Result<Config, ConfigError> {
        let mut cfg: Config =
            toml::from_str(text).map_err(|e| ConfigError::Parse { path: path.to_owned(), message: e.to_string() })?;
        cfg.source_path = path.to_owned();
        let base = path.parent().unwrap_or(Path::new("."));
        cfg.assets_root = match &cfg.assets_dir {
            Some(d) => assets::resolve(d, &assets::default_assets_dir(), base),
            None => assets::default_assets_dir(),
        };
        cfg.validate()?;
        Ok(cfg)
    }

    /// Resolves a path value from this config (`${assets}` and relative paths).
    pub fn resolve(&self, value: &str) -> PathBuf {
        assets::resolve(value, &self.assets_root, self.source_path.parent().unwrap_or(Path::new(".")))
    }

    pub fn model_path(&self) -> PathBuf {
        self.resolve(&self.model.path)
    }

    pub fn class_filter(&self) -> Vec<u32> {
        self.model.classes.iter().filter_map(|c| class_id_by_name(c)).collect()
    }

    fn validate(&self) -> Result<(), ConfigError> {
        let p = &self.source_path;
        let model = self.model_path();
        if !model.is_file() {
            return Err(invalid(p, "model.path", format!("\"{}\"", self.model.path), format!("no model file at {}", model.display())));
        }
        if !(0.0..=1.0).contains(&self.model.confidence) {
            return Err(invalid(p, "model.confidence", self.model.confidence, "must be within 0..1"));
        }
        if !(0.0..=1.0).contains(&self.model.nms_iou) {
            return Err(invalid(p, "model.nms_iou", self.model.nms_iou, "must be within 0..1"));
        }
        for (k, v) in [("model.max_input_width", self.model.max_input_width), ("model.max_input_height", self.model.max_input_height)] {
            if v < 32 || v % 32 != 0 {
                return Err(invalid(p, k, v, "must be a positive multiple of 32 (the model stride)"));
            }
        }
        for (i, c) in self.model.classes.iter().enumerate() {
            if class_id_by_name(c).is_none() {
                return Err(invalid(p, format!("model.classes[{i}]"), format!("\"{c}\""), "not a COCO class name"));
            }
        }
        for (i, ep) in self.model.execution_providers.iter().enumerate() {
            if !["tensorrt", "cuda", "cpu"].contains(&ep.as_str()) {
                return Err(invalid(p, format!("model.execution_providers[{i}]"), format!("\"{ep}\""), "must be tensorrt, cuda or cpu"));
            }
        }
        if self.model.intra_threads == 0 {
            return Err(invalid(p, "model.intra_threads", 0, "must be at least 1"));
        }
        let t = &self.tracker;
        if !(0.0 < t.low_threshold && t.low_threshold <= t.high_threshold && t.high_threshold <= 1.0) {
            return Err(invalid(p, "tracker.low_threshold / tracker.high_threshold", format!("{} / {}", t.low_threshold, t.high_threshold), "need 0 < low <= high <= 1"));
        }
        if t.min_hits == 0 {
            return Err(invalid(p, "tracker.min_hits", 0, "must be at least 1"));
        }
        if !(self.pole.lat_deg.abs() <= 90.0) {
            return Err(invalid(p, "pole.lat_deg", self.pole.lat_deg, "must be within -90..90"));
        }
        if !(self.pole.lon_deg.abs() <= 180.0) {
            return Err(invalid(p, "pole.lon_deg", self.pole.lon_deg, "must be within -180..180"));
        }
        if !(self.cpm.rate_hz > 0.0 && self.cpm.rate_hz <= 10.0) {
            return Err(invalid(p, "cpm.rate_hz", self.cpm.rate_hz, "must be within (0, 10] (TS 103 324: 1..10 Hz)"));
        }
        if self.cpm.max_message_bytes < 200 {
            return Err(invalid(p, "cpm.max_message_bytes", self.cpm.max_message_bytes, "must be at least 200"));
        }
        if let Some(url) = &self.obu.url {
            v2x::link::parse_udp_url(url).map_err(|why| invalid(p, "obu.url", format!("\"{url}\""), why))?;
        }
        if self.cameras.is_empty() {
            return Err(invalid(p, "camera", "[]", "at least one [[camera]] is needed"));
        }
        let mut names = std::collections::HashSet::new();
        let mut ids = std::collections::HashSet::new();
        for (i, c) in self.cameras.iter().enumerate() {
            let key = |k: &str| format!("camera[{i}].{k}");
            if !names.insert(c.name.clone()) {
                return Err(invalid(p, key("name"), format!("\"{}\"", c.name), "camera names must be unique"));
            }
            if !ids.insert(c.sensor_id) {
                return Err(invalid(p, key("sensor_id"), c.sensor_id, "sensor ids must be unique"));
            }
            if c.queue_capacity == 0 {
                return Err(invalid(p, key("queue_capacity"), 0, "must be at least 1"));
            }
            if c.roi.width < 32 || c.roi.height < 32 {
                return Err(invalid(p, key("roi"), format!("{}x{}", c.roi.width, c.roi.height), "ROI must be at least 32x32 pixels"));
            }
            if !c.roi.polygon.is_empty() && c.roi.polygon.len() < 3 {
                return Err(invalid(p, key("roi.polygon"), c.roi.polygon.len(), "a polygon needs at least 3 points"));
            }
            let cal_path = self.resolve(&c.calibration);
            let cal = Calibration::load(&cal_path)
                .map_err(|e| invalid(p, key("calibration"), format!("\"{}\"", c.calibration), e.to_string()))?;
            if c.roi.x + c.roi.width > cal.image_width || c.roi.y + c.roi.height > cal.image_height {
                return Err(invalid(
                    p,
                    key("roi"),
                    format!("x={} y={} width={} height={}", c.roi.x, c.roi.y, c.roi.width, c.roi.height),
                    format!("ROI lies outside the {}x{} frame of its calibration", cal.image_width, cal.image_height),
                ));
            }
            match &c.source {
                SourceConfig::File { path, .. } => {
                    let f = self.resolve(path);
                    if !f.is_file() {
                        return Err(invalid(p, key("source.path"), format!("\"{path}\""), format!("no video file at {}", f.display())));
                    }
                }
                SourceConfig::Images { dir, fps, .. } => {
                    if !self.resolve(dir).is_dir() {
                        return Err(invalid(p, key("source.dir"), format!("\"{dir}\""), "not a directory"));
                    }
                    if !(*fps > 0.0) {
                        return Err(invalid(p, key("source.fps"), fps, "must be positive"));
                    }
                }
                SourceConfig::V4l2 { fourcc, .. } => {
                    if fourcc.len() != 4 {
                        return Err(invalid(p, key("source.fourcc"), format!("\"{fourcc}\""), "a FOURCC has exactly 4 characters"));
                    }
                }
                SourceConfig::Gstreamer { pipeline } => {
                    if !pipeline.contains("appsink") {
                        return Err(invalid(p, key("source.pipeline"), format!("\"{pipeline}\""), "an OpenCV GStreamer pipeline must end in appsink"));
                    }
                }
                #[cfg(feature = "realsense")]
                SourceConfig::Realsense { .. } => {}
            }
        }
        if let Some(m) = &self.merge {
            if !self.cameras.iter().any(|c| c.name == m.camera) {
                return Err(invalid(p, "merge.camera", format!("\"{}\"", m.camera), "no [[camera]] has this name"));
            }
            v2x::link::parse_udp_url(&m.url).map_err(|why| invalid(p, "merge.url", format!("\"{}\"", m.url), why))?;
            if !(m.rate_hz > 0.0 && m.rate_hz <= 50.0) {
                return Err(invalid(p, "merge.rate_hz", m.rate_hz, "must be within (0, 50]"));
            }
            for (i, c) in m.classes.iter().enumerate() {
                if class_id_by_name(c).is_none() {
                    return Err(invalid(p, format!("merge.classes[{i}]"), format!("\"{c}\""), "not a COCO class name"));
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A minimal valid config, as a site would write it, placed in the repo's configs/ folder.
    fn base() -> String {
        r#"
[model]
path = "${assets}/models/yolov8n-coco-fp32-dynamic.onnx"
[pole]
lat_deg = 52.0
lon_deg = 10.0
station_id = 7
[[camera]]
name = "left"
sensor_id = 1
heading_deg = 90.0
calibration = "../calibration/left.toml"
source = { kind = "file", path = "${assets}/data/videos/roadside-along-road-1.mp4" }
roi = { x = 0, y = 100, width = 640, height = 252 }
"#
        .to_string()
    }

    fn parse(text: &str) -> Result<Config, ConfigError> {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/test.toml");
        Config::from_toml(text, &path)
    }

    #[test]
    fn minimal_config_gets_defaults() {
        let c = parse(&base()).unwrap();
        assert_eq!(c.cpm.rate_hz, 5.0);
        assert_eq!(c.model.execution_providers, vec!["tensorrt", "cuda", "cpu"]);
        assert_eq!(c.class_filter(), vec![0, 1, 2, 3, 5, 7]);
        assert!(c.model_path().is_file());
        assert_eq!(c.obu.framing, v2x::framing::Framing::BtpB);
    }

    #[test]
    fn errors_name_the_key_and_value() {
        let cases = [
            (base().replace("heading_deg = 90.0", "heading_deg = 90.0\nzoom = 2"), "zoom"),
            (base().replace("yolov8n-coco-fp32-dynamic.onnx", "missing.onnx"), "model.path"),
            (base().replace("y = 100, width = 640, height = 252", "y = 200, width = 640, height = 252"), "camera[0].roi"),
            (base().replace("[pole]", "[cpm]\nrate_hz = 50.0\n[pole]"), "cpm.rate_hz"),
            (base().replace("[pole]", "[obu]\nurl = \"tcp://1.2.3.4:5\"\n[pole]"), "obu.url"),
            (base().replace("[pole]", "[obu]\nframing = \"ip\"\n[pole]"), "framing"),
            (base().replace("[pole]", "[model]\n[pole]"), "model"),
            (base().replace("kind = \"file\"", "kind = \"floppy\""), "floppy"),
            (base().replace("../calibration/left.toml", "../calibration/none.toml"), "camera[0].calibration"),
            (base().replace("lat_deg = 52.0", "lat_deg = 152.0"), "pole.lat_deg"),
            (base().replace("fp32-dynamic.onnx\"", "fp32-dynamic.onnx\"\nclasses = [\"car\", \"spaceship\"]"), "model.classes[1]"),
        ];
        for (text, needle) in cases {
            let e = parse(&text).expect_err(needle).to_string();
            assert!(e.contains(needle), "error for {needle} does not name it: {e}");
            assert!(e.contains("test.toml"), "error does not name the file: {e}");
        }
    }

    #[test]
    fn calibration_order_above_two_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let cal = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("calibration/left.toml")).unwrap();
        let bad = cal.replace("order = 2", "order = 3");
        let p = dir.path().join("bad.toml");
        std::fs::write(&p, bad).unwrap();
        let text = base().replace("../calibration/left.toml", &p.to_string_lossy());
        let e = parse(&text).unwrap_err().to_string();
        assert!(e.contains("above 2") && e.contains("bad.toml"), "{e}");
    }
}
