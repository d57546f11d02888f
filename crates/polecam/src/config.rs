//! The one config loader. Each stage owns its section — its serde struct (`deny_unknown_fields`,
//! explicit defaults) and its checks — and this module composes them: it parses the file,
//! resolves paths (`${assets}`, relative to the file), loads every camera's calibration once,
//! runs the checks that span sections, and collects **every** problem before it reports, each
//! naming the file, the key and the value at fault.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::Deserialize;

use crate::assets;
use crate::capture::SourceConfig;
use crate::detect::{ModelConfig, RuntimeConfig};
use crate::emit::{CameraGeometry, CpmConfig, EmitConfig, ObuConfig, PoleConfig};
use crate::geometry::{Calibration, GeometryConfig};
use crate::merge::MergeOutputConfig;
use crate::roi::{FarField, RoiConfig};
use crate::telemetry::health::TelemetryConfig;
use crate::track::TrackerConfig;
use crate::validation::{quoted, Problems};

pub use v2x::problems::ConfigError;

/// A config's sections, generic over what a camera is: [`ConfigFile`] is the file as written
/// (each camera its raw `[[camera]]` table), [`Config`] the loaded, validated state (each
/// camera with its calibration loaded). Only [`Config::load`] turns one into the other, so no
/// loaded part is ever missing.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sections<C> {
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
    pub cameras: Vec<C>,
    #[serde(default)]
    pub telemetry: TelemetryConfig,
    /// The robot's own unit: a gate ROI whose occupancy becomes the moderator's merge signal.
    #[serde(default)]
    pub merge: Option<MergeOutputConfig>,
    /// TS 103 097: sign the CPMs when polecam builds the GN packet (`gn` / `eth://`).
    #[serde(default)]
    pub security: v2x::security::SecurityConfig,
    /// A broker for the city backend: CPMs on geographic topics, health retained.
    #[serde(default)]
    pub mqtt: v2x::mqtt::MqttConfig,
    /// Images that leave the process (live view, annotated frames, recordings): people and
    /// plates pixelated (`"mask"`, the default) or not (`"off"`, logged).
    #[serde(default)]
    pub privacy: crate::privacy::Privacy,
    /// Recording in MCAP (`polecam run --record FILE.mcap`).
    #[serde(default)]
    pub record: crate::record::RecordConfig,

    /// Where the file was and what `${assets}` became (set as it is read).
    #[serde(skip)]
    pub source_path: PathBuf,
    #[serde(skip)]
    pub assets_root: PathBuf,
}

/// The file as written.
pub type ConfigFile = Sections<CameraConfig>;
/// The loaded, validated config.
pub type Config = Sections<Camera>;

/// A camera of a loaded config: its `[[camera]]` table and its calibration, loaded once.
#[derive(Debug, Clone)]
pub struct Camera {
    pub config: CameraConfig,
    pub calibration: Arc<Calibration>,
}

impl std::ops::Deref for Camera {
    type Target = CameraConfig;
    fn deref(&self) -> &CameraConfig {
        &self.config
    }
}

impl std::ops::DerefMut for Camera {
    fn deref_mut(&mut self) -> &mut CameraConfig {
        &mut self.config
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub name: String,
    pub sensor_id: u8,
    /// Direction along the road the camera looks, degrees clockwise from North.
    pub heading_deg: f64,
    /// Horizontal field of view of the colour stream (D455 colour: 90°).
    #[serde(default = "default_hfov_deg")]
    pub hfov_deg: f64,
    pub calibration: String,
    pub source: SourceConfig,
    pub roi: RoiConfig,
    /// A second crop at native resolution around the far end of the lane, in the same
    /// inference call: `"auto"` (placed from the calibration), `"off"`, or `{ x, y, width, height }`.
    #[serde(default)]
    pub far_field: FarField,
    /// Frames waiting between capture and inference; the oldest is dropped when full.
    #[serde(default = "default_queue_capacity")]
    pub queue_capacity: usize,
    /// The moved-camera check (`capture::diagnosis::Alignment`), off by default: on the
    /// elevated demo footage looped at real time it raised a false "moved" while buses filled
    /// the view (bench/RESULTS.md, 2026-12-23 (3)).
    #[serde(default)]
    pub check_moved: bool,
}
fn default_hfov_deg() -> f64 {
    90.0
}
fn default_queue_capacity() -> usize {
    1
}

impl Config {
    /// Reads, parses and validates a config file.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        Self::from_toml(&v2x::problems::read_text(path)?, path)
    }

    /// [`Self::load`] with the command line's overrides applied before validation, so that
    /// what is checked is what runs (a `--framing gn` makes `sign+verify` valid, a bad
    /// `--mqtt` URL is refused with the file's other problems).
    pub fn load_with(path: &Path, overrides: &Overrides) -> Result<Config, ConfigError> {
        Self::from_toml_with(&v2x::problems::read_text(path)?, path, overrides)
    }

    /// Parses TOML text as if read from `path` (used by tests and `check`).
    pub fn from_toml(text: &str, path: &Path) -> Result<Config, ConfigError> {
        Self::from_toml_with(text, path, &Overrides::default())
    }

    pub fn from_toml_with(text: &str, path: &Path, overrides: &Overrides) -> Result<Config, ConfigError> {
        let mut file: ConfigFile = v2x::problems::parse_toml(text, path)?;
        overrides.apply(&mut file);
        file.source_path = path.to_owned();
        let base = path.parent().unwrap_or(Path::new("."));
        file.assets_root = match &file.assets_dir {
            Some(d) => assets::resolve(d, &assets::default_assets_dir(), base),
            None => assets::default_assets_dir(),
        };
        let mut problems = Problems::default();
        let calibrations = file.validate(&mut problems);
        problems.into_result(path)?;
        Ok(file.into_loaded(calibrations))
    }

    /// The CPM scheduler's view: the pole, `[cpm]`, and each camera's sector from its ROI,
    /// field of view and calibrated range.
    pub fn emit_config(&self) -> EmitConfig {
        let mut cameras = Vec::new();
        for c in &self.cameras {
            let cal = &c.calibration;
            // The sector is as deep as what is reported, so that no sent object lies outside it.
            let range_m = crate::geometry::project::report_range_m(cal, &self.geometry);
            let mut geometry = CameraGeometry::new(
                c.sensor_id,
                c.heading_deg,
                c.hfov_deg,
                c.roi.x,
                c.roi.width,
                cal.image_width,
                range_m,
            );
            if let Some((lat, lon)) = cal.origin_deg() {
                let offset = v2x::geo::LocalFrame::new(self.pole.lat_deg, self.pole.lon_deg).to_local(lat, lon);
                geometry.origin_offset_m = offset;
                // Objects are reported within the range of the calibration origin; seen from
                // the pole that reaches as far again as the two stand apart.
                geometry.sensor.range_m = range_m + offset.0.hypot(offset.1);
            }
            let footprint = self.ground_footprint(c, range_m);
            let geometry = match geometry.clone().with_column_footprint(footprint) {
                Some(g) => g,
                None => {
                    tracing::warn!("camera '{}': its ROI sees no ground within {range_m:.0} m; the CPM's sector comes from hfov_deg", c.name);
                    geometry
                }
            };
            cameras.push(geometry);
        }
        EmitConfig::new(self.pole.station_id, &self.pole, &self.cpm, cameras)
    }
}

/// What a command line may set over the file (`polecam run --obu/--framing/--pcap/--mqtt`).
#[derive(Debug, Clone, Default)]
pub struct Overrides {
    pub obu_url: Option<String>,
    pub framing: Option<v2x::framing::Framing>,
    pub pcap: Option<String>,
    pub mqtt_url: Option<String>,
    /// `--record FILE.mcap` over `[record] path`.
    pub record: Option<String>,
}

impl Overrides {
    fn apply(&self, file: &mut ConfigFile) {
        if let Some(u) = &self.obu_url {
            file.obu.url = Some(u.clone());
        }
        if let Some(f) = self.framing {
            file.obu.framing = f;
        }
        if let Some(r) = &self.record {
            file.record.path = Some(r.clone());
        }
        if let Some(p) = &self.pcap {
            file.obu.pcap = Some(p.clone());
        }
        if let Some(u) = &self.mqtt_url {
            file.mqtt.url = Some(u.clone());
        }
    }
}

impl Config {
    /// The far-field tiles `far_field = "auto"` plans for this camera at its calibrated frame
    /// size (a dynamic-input model assumed; the camera path plans the same at its first frame).
    pub fn far_field_plan(&self, c: &Camera) -> Option<crate::geometry::far_field::FarFieldPlan> {
        let cal = &c.calibration;
        let ground =
            cal.ground_model(c.heading_deg, self.geometry.ground_model == crate::geometry::GroundModelChoice::Line);
        let (iw, ih) = self.model.near_input_size(c.roi.width, c.roi.height, None);
        let near = crate::roi::Letterbox::new(c.roi.rect(), iw, ih);
        if near.gain >= 0.99 {
            return None;
        }
        let range_m = crate::geometry::project::report_range_m(cal, &self.geometry);
        crate::geometry::far_field::for_camera(
            cal,
            &ground,
            &near,
            range_m,
            self.model.far_field_budget_px,
            self.model.far_field_min_object_px,
        )
    }

    /// Where this camera's objects can lie (East/North m from its calibration origin): the
    /// ground model at the pixels the detector looks at — the ROI's columns from the frame's
    /// top to the ROI's bottom (the far-field tiles sit above the ROI's near rows), widened to
    /// the far field's columns — within the reporting range.
    /// Each point carries its column as a share of the frame's width (for a partial cover).
    fn ground_footprint(&self, c: &Camera, range_m: f64) -> Vec<(f64, f64, f64)> {
        let cal = &c.calibration;
        let ground =
            cal.ground_model(c.heading_deg, self.geometry.ground_model == crate::geometry::GroundModelChoice::Line);
        let (mut u0, mut u1) = (c.roi.x as f64, (c.roi.x + c.roi.width) as f64);
        let v1 = (c.roi.y + c.roi.height) as f64;
        match &c.far_field {
            FarField::Rect(f) => (u0, u1) = (u0.min(f.x as f64), u1.max((f.x + f.width) as f64)),
            FarField::Auto => match self.far_field_plan(c) {
                Some(plan) => {
                    for t in &plan.tiles {
                        (u0, u1) = (u0.min(t.x as f64), u1.max((t.x + t.width) as f64));
                    }
                }
                None => {
                    let (far_u, _) = cal.line.point_at(cal.distance.s_max.min(cal.line.length()));
                    let half = self.model.max_input_width as f64 / 4.0;
                    (u0, u1) = (u0.min((far_u - half).max(0.0)), u1.max((far_u + half).min(cal.image_width as f64)));
                }
            },
            FarField::Off => {}
        }
        let (cols, rows) = (48, 96);
        let mut out = Vec::with_capacity((cols + 1) * (rows + 1));
        for i in 0..=cols {
            for j in 0..=rows {
                let (u, v) = (u0 + (u1 - u0) * i as f64 / cols as f64, v1 * j as f64 / rows as f64);
                if let Some(p) = ground.locate(u, v) {
                    if p.east_m.is_finite() && p.north_m.is_finite() && p.east_m.hypot(p.north_m) <= range_m {
                        out.push((u / cal.image_width.max(1) as f64, p.east_m, p.north_m));
                    }
                }
            }
        }
        out
    }
}

impl ConfigFile {
    /// The same sections, each camera with its calibration. Called only when validation found
    /// no problem, so every calibration loaded.
    fn into_loaded(self, calibrations: Vec<Option<Arc<Calibration>>>) -> Config {
        let Sections {
            assets_dir,
            runtime,
            model,
            tracker,
            geometry,
            pole,
            cpm,
            obu,
            cameras,
            telemetry,
            merge,
            security,
            mqtt,
            privacy,
            record,
            source_path,
            assets_root,
        } = self;
        let cameras = cameras
            .into_iter()
            .zip(calibrations)
            .filter_map(|(config, cal)| Some(Camera { config, calibration: cal? }))
            .collect();
        Sections {
            assets_dir,
            runtime,
            model,
            tracker,
            geometry,
            pole,
            cpm,
            obu,
            cameras,
            telemetry,
            merge,
            security,
            mqtt,
            privacy,
            record,
            source_path,
            assets_root,
        }
    }
}

impl<C> Sections<C> {
    /// Resolves a path value from this config (`${assets}` and relative paths).
    pub fn resolve(&self, value: &str) -> PathBuf {
        assets::resolve(value, &self.assets_root, self.source_path.parent().unwrap_or(Path::new(".")))
    }

    pub fn model_path(&self) -> PathBuf {
        self.resolve(&self.model.path)
    }

    /// The configured ONNX Runtime library, resolved (else ORT_DYLIB_PATH is used).
    pub fn onnxruntime_library(&self) -> Option<PathBuf> {
        self.runtime.onnxruntime_library.as_ref().map(|p| self.resolve(p))
    }
}

impl ConfigFile {
    /// Every section's own checks, then the ones across sections; loads each camera's
    /// calibration (None where it could not be, with the problem added).
    fn validate(&self, problems: &mut Problems) -> Vec<Option<Arc<Calibration>>> {
        let mut calibrations = Vec::with_capacity(self.cameras.len());
        let model = self.model_path();
        problems.require(
            model.is_file(),
            "model.path",
            quoted(&self.model.path),
            format!("no model file at {}", model.display()),
        );
        self.runtime.validate(problems);
        self.model.validate(problems);
        self.tracker.validate(problems);
        self.geometry.validate(problems);
        self.pole.validate(problems);
        self.cpm.validate(problems);
        self.obu.validate(problems);
        self.mqtt.validate(problems);
        self.security.validate(problems);
        self.record.validate(problems);
        self.telemetry.validate(problems);
        if self.security.mode == v2x::security::SecurityMode::SignVerify
            && self.obu.framing != v2x::framing::Framing::Gn
        {
            problems.push("security.mode", "\"sign+verify\"", "polecam signs only the GN packets it builds (obu.framing = \"gn\" or an eth:// link); with btp-b the OBU signs");
        }
        problems.require(!self.cameras.is_empty(), "camera", "[]", "at least one [[camera]] is needed");
        let mut names = std::collections::HashSet::new();
        let mut ids = std::collections::HashSet::new();
        for i in 0..self.cameras.len() {
            let key = |k: &str| format!("camera[{i}].{k}");
            let c = &self.cameras[i];
            problems.require(names.insert(c.name.clone()), key("name"), quoted(&c.name), "camera names must be unique");
            problems.require(ids.insert(c.sensor_id), key("sensor_id"), c.sensor_id, "sensor ids must be unique");
            problems.require(c.queue_capacity > 0, key("queue_capacity"), c.queue_capacity, "must be at least 1");
            c.roi.validate(&key("roi"), problems);
            c.source.validate(&key("source"), &|p| self.resolve(p), problems);
            let loaded = match Calibration::load(&self.resolve(&c.calibration)) {
                Ok(cal) => {
                    if let FarField::Rect(f) = &c.far_field {
                        problems.require(
                            f.width >= 32
                                && f.height >= 32
                                && f.x + f.width <= cal.image_width
                                && f.y + f.height <= cal.image_height,
                            key("far_field"),
                            format!("x={} y={} width={} height={}", f.x, f.y, f.width, f.height),
                            format!(
                                "must be at least 32x32 and inside the {}x{} frame of its calibration",
                                cal.image_width, cal.image_height
                            ),
                        );
                    }
                    let r = &c.roi;
                    problems.require(
                        r.x + r.width <= cal.image_width && r.y + r.height <= cal.image_height,
                        key("roi"),
                        format!("x={} y={} width={} height={}", r.x, r.y, r.width, r.height),
                        format!(
                            "ROI lies outside the {}x{} frame of its calibration",
                            cal.image_width, cal.image_height
                        ),
                    );
                    Some(Arc::new(cal))
                }
                Err(e) => {
                    problems.push(key("calibration"), quoted(&c.calibration), e.to_string());
                    None
                }
            };
            calibrations.push(loaded);
        }
        if let Some(m) = &self.merge {
            let names: Vec<&str> = self.cameras.iter().map(|c| c.name.as_str()).collect();
            m.validate(&names, problems);
        }
        calibrations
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
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/test.toml");
        Config::from_toml(text, &path)
    }

    #[test]
    fn minimal_config_gets_defaults() {
        let c = parse(&base()).unwrap();
        assert_eq!(c.cpm.rate_hz, 5.0);
        assert_eq!(c.model.execution_providers, vec!["tensorrt", "cuda", "cpu"]);
        // With COCO's labels the default road classes are the six ids the CPM always carried.
        let coco = crate::detect::Labels::coco();
        let ids: Vec<u32> = coco.ids_of(&c.model.road_class_filter()).into_iter().map(|(i, _)| i).collect();
        assert_eq!(ids, vec![0, 1, 2, 3, 5, 7]);
        assert!(c.model_path().is_file());
        assert_eq!(c.obu.framing, v2x::framing::Framing::BtpB);
    }

    #[test]
    fn errors_name_the_key_and_value() {
        let cases = [
            (base().replace("heading_deg = 90.0", "heading_deg = 90.0\nzoom = 2"), "zoom"),
            (base().replace("yolov8n-coco-fp32-dynamic.onnx", "missing.onnx"), "model.path"),
            (
                base().replace("y = 100, width = 640, height = 252", "y = 200, width = 640, height = 252"),
                "camera[0].roi",
            ),
            (base().replace("[pole]", "[cpm]\nrate_hz = 50.0\n[pole]"), "cpm.rate_hz"),
            (base().replace("[pole]", "[obu]\nurl = \"tcp://1.2.3.4:5\"\n[pole]"), "obu.url"),
            (base().replace("[pole]", "[obu]\nframing = \"ip\"\n[pole]"), "framing"),
            (base().replace("[pole]", "[model]\n[pole]"), "model"),
            (base().replace("kind = \"file\"", "kind = \"floppy\""), "floppy"),
            (base().replace("../calibration/left.toml", "../calibration/none.toml"), "camera[0].calibration"),
            (base().replace("lat_deg = 52.0", "lat_deg = 152.0"), "pole.lat_deg"),
            (
                base().replace("fp32-dynamic.onnx\"", "fp32-dynamic.onnx\"\nclasses = [\"car\", \"spaceship\"]"),
                "model.classes[1]",
            ),
        ];
        for (text, needle) in cases {
            let e = parse(&text).expect_err(needle).to_string();
            assert!(e.contains(needle), "error for {needle} does not name it: {e}");
            assert!(e.contains("test.toml"), "error does not name the file: {e}");
        }
    }

    /// The command line's values are validated with the file, as the run will use them.
    #[test]
    fn the_effective_config_is_what_is_validated() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/test.toml");
        let text = base() + "[obu]\nurl = \"eth://lo\"\nframing = \"btp-b\"\n";
        let err = Config::from_toml(&text, &path).unwrap_err().to_string();
        assert!(err.contains("obu.framing"), "{err}");
        let gn = Overrides { framing: Some(v2x::framing::Framing::Gn), ..Default::default() };
        let c = Config::from_toml_with(&text, &path, &gn).unwrap();
        assert_eq!(c.obu.framing, v2x::framing::Framing::Gn);
        // A list of brokers is one cluster's nodes; a wrong one is named with its place.
        let cluster = Overrides { mqtt_url: Some("mqtt://127.0.0.1:1883,mqtt://127.0.0.1:1884".into()), ..gn.clone() };
        assert!(Config::from_toml_with(&text, &path, &cluster).is_ok());
        let bad_broker = Overrides { mqtt_url: Some("mqtt://127.0.0.1:1883,udp://127.0.0.1:1884".into()), ..gn };
        let err = Config::from_toml_with(&text, &path, &bad_broker).unwrap_err().to_string();
        assert!(err.contains("mqtt.url") && err.contains("broker 2 of 2"), "{err}");
    }

    #[test]
    fn every_problem_is_reported_at_once() {
        let text = base()
            .replace("lat_deg = 52.0", "lat_deg = 152.0")
            .replace("[pole]", "[cpm]\nrate_hz = 50.0\n[pole]")
            .replace("../calibration/left.toml", "../calibration/none.toml");
        let e = parse(&text).unwrap_err();
        let problems = e.problems();
        assert_eq!(problems.len(), 3, "{problems:?}");
        for key in ["pole.lat_deg", "cpm.rate_hz", "camera[0].calibration"] {
            assert!(problems.iter().any(|p| p.contains(key)), "{key} missing from {problems:?}");
        }
        let text = e.to_string();
        assert!(text.contains("test.toml: 3 problems") && text.lines().count() == 4, "{text}");
    }

    #[test]
    fn the_calibration_is_loaded_once_into_the_config() {
        let c = parse(&base()).unwrap();
        let cal = &c.cameras[0].calibration;
        assert_eq!(cal.camera, "left");
        // The sector reaches as far as the reporting range from the calibration origin, seen
        // from the pole (this test's pole stands elsewhere than the calibration's origin).
        let cam = &c.emit_config().cameras[0];
        let (e, n) = cam.origin_offset_m;
        assert!(
            (cam.sensor.range_m - crate::geometry::project::report_range_m(cal, &c.geometry) - e.hypot(n)).abs() < 1e-6
        );
    }

    #[test]
    fn calibration_order_above_two_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let cal =
            std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../calibration/left.toml")).unwrap();
        let bad = cal.replace("order = 2", "order = 3");
        let p = dir.path().join("bad.toml");
        std::fs::write(&p, bad).unwrap();
        let text = base().replace("../calibration/left.toml", &p.to_string_lossy());
        let e = parse(&text).unwrap_err().to_string();
        assert!(e.contains("above 2") && e.contains("bad.toml"), "{e}");
    }
}
