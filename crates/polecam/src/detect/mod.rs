//! The detector: an ONNX Runtime session (through `ort`, library loaded at run time) with
//! execution providers chosen by config in order of preference (TensorRT → CUDA → CPU).
//! Which provider is active, and why the others were skipped, is logged once and kept for
//! health output.

pub mod decode;
pub mod labels;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ort::ep::{self, ExecutionProvider as _};
use ort::session::Session;
use ort::value::{TensorRef, ValueType};

pub use decode::Decoder;
pub use labels::Labels;

use serde::Deserialize;

use crate::assets;
use crate::validation::{quoted, Problems};
use v2x::road_class::RoadClass;

// ---- config: `[runtime]` and `[model]` ----

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RuntimeConfig {
    /// Path of `libonnxruntime.so.*`; else `ORT_DYLIB_PATH`.
    pub onnxruntime_library: Option<String>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    pub path: String,
    /// The layout of the model's output, which the decoder reads: `"ultralytics"` (YOLOv8,
    /// YOLO11, YOLOv12: `[1, 4 + classes, anchors]`, boxes then class scores, no objectness,
    /// NMS ours). Another layout is another variant here and another decoder beside it.
    pub head: Head,
    /// The model's class labels by class index (`0 = "person"`); absent: the `names` the
    /// model's metadata holds (every Ultralytics export writes them), else COCO's 80.
    pub labels: Option<std::collections::BTreeMap<String, String>>,
    /// Which road class a label is (`"auto-rickshaw" = "motorcycle"`), for labels the built-in
    /// vocabulary does not know or where a site decides otherwise; see `detect::labels`.
    pub road_classes: std::collections::BTreeMap<String, String>,
    /// Largest input width/height for models with dynamic H/W; the ROI is scaled to fit, never
    /// up, and rounded up to the model stride.
    pub max_input_width: u32,
    pub max_input_height: u32,
    /// Feed an ROI-shaped input (false: letterbox the ROI into a square max_input_width²).
    pub roi_shaped_input: bool,
    pub confidence: f32,
    /// The privacy mask's own threshold (persons and vehicles; its own NMS, so the tracker's
    /// detections do not change): a person too faint to track must still be masked.
    pub mask_confidence: f32,
    pub nms_iou: f32,
    /// The road classes tracked and reported (a label of the vocabulary, e.g. `"person"`,
    /// names its road class too); empty = every class the model has, road user or not.
    pub classes: Vec<String>,
    /// In order of preference: "tensorrt", "cuda", "cpu".
    pub execution_providers: Vec<String>,
    pub tensorrt_engine_cache: Option<String>,
    pub tensorrt_fp16: bool,
    /// TensorRT INT8 (the Jetson): a QDQ model from `polecam model quantize` carries its own
    /// scales; an FP32 model needs `tensorrt_int8_calibration_table`.
    pub tensorrt_int8: bool,
    /// The calibration table `polecam model quantize` writes beside the INT8 model
    /// (`OUT.calibration.flatbuffers`, ONNX Runtime's format), for TensorRT's INT8 build of the
    /// FP32 source model. TensorRT refuses a table for a model that has Q/DQ nodes.
    pub tensorrt_int8_calibration_table: Option<String>,
    pub intra_threads: usize,
    /// `far_field = "auto"`: the model-input pixels the far tiles may add to the near field's
    /// (their inference budget; default 640 × 160, 62 % of a 640 × 256 near field).
    pub far_field_budget_px: u32,
    /// `far_field = "auto"`: the near field loses a vehicle whose smallest side (a car's
    /// height) spans fewer model-input pixels than this; the far tiles start there.
    pub far_field_min_object_px: f64,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            head: Head::Ultralytics,
            labels: None,
            road_classes: Default::default(),
            path: format!("{}/models/yolov8n-coco-fp32-dynamic.onnx", assets::ASSETS_VAR),
            max_input_width: 640,
            max_input_height: 640,
            roi_shaped_input: true,
            confidence: 0.25,
            mask_confidence: 0.05,
            nms_iou: 0.45,
            classes: RoadClass::ALL.iter().map(|c| c.name().to_string()).collect(),
            execution_providers: vec!["tensorrt".into(), "cuda".into(), "cpu".into()],
            tensorrt_engine_cache: Default::default(),
            tensorrt_fp16: true,
            tensorrt_int8: Default::default(),
            tensorrt_int8_calibration_table: Default::default(),
            intra_threads: 1,
            far_field_budget_px: 640 * 160,
            far_field_min_object_px: 14.0,
        }
    }
}

impl RuntimeConfig {
    pub fn validate(&self, _problems: &mut Problems) {}
}

impl ModelConfig {
    /// Checks `[model]` (the model file's existence is checked where paths are resolved).
    pub fn validate(&self, problems: &mut Problems) {
        problems.require(
            (0.0..=1.0).contains(&self.confidence),
            "model.confidence",
            self.confidence,
            "must be within 0..1",
        );
        problems.require(
            (0.0..=1.0).contains(&self.mask_confidence),
            "model.mask_confidence",
            self.mask_confidence,
            "must be within 0..1",
        );
        problems.require((0.0..=1.0).contains(&self.nms_iou), "model.nms_iou", self.nms_iou, "must be within 0..1");
        for (k, v) in
            [("model.max_input_width", self.max_input_width), ("model.max_input_height", self.max_input_height)]
        {
            problems.require(v >= 32 && v % 32 == 0, k, v, "must be a positive multiple of 32 (the model stride)");
        }
        for (i, c) in self.classes.iter().enumerate() {
            problems.require(
                labels::road_class_named(c).is_some(),
                format!("model.classes[{i}]"),
                quoted(c),
                format!("not a road class (one of {})", road_class_list()),
            );
        }
        for (label, c) in &self.road_classes {
            problems.require(
                RoadClass::from_name(c).is_some(),
                format!("model.road_classes.\"{label}\""),
                quoted(c),
                format!("not a road class (one of {})", road_class_list()),
            );
        }
        if let Some(table) = &self.labels {
            if let Err(why) = Labels::for_model(self, None) {
                problems.push("model.labels", format!("{} labels", table.len()), why);
            }
        }
        for (i, ep) in self.execution_providers.iter().enumerate() {
            problems.require(
                ["tensorrt", "cuda", "cpu"].contains(&ep.as_str()),
                format!("model.execution_providers[{i}]"),
                quoted(ep),
                "must be tensorrt, cuda or cpu",
            );
        }
        problems.require(self.intra_threads > 0, "model.intra_threads", self.intra_threads, "must be at least 1");
        if let Some(t) = &self.tensorrt_int8_calibration_table {
            problems.require(
                self.tensorrt_int8,
                "model.tensorrt_int8_calibration_table",
                quoted(t),
                "is read only with model.tensorrt_int8 = true",
            );
            problems.require(
                std::path::Path::new(t).is_file(),
                "model.tensorrt_int8_calibration_table",
                quoted(t),
                "no such file (polecam model quantize writes OUT.calibration.flatbuffers)",
            );
        }
        problems.require(
            self.far_field_budget_px >= crate::roi::STRIDE * crate::roi::STRIDE,
            "model.far_field_budget_px",
            self.far_field_budget_px,
            "must hold at least one 32x32 tile",
        );
        problems.require(
            self.far_field_min_object_px > 0.0,
            "model.far_field_min_object_px",
            self.far_field_min_object_px,
            "must be positive",
        );
    }

    /// The near field's model input for an ROI of `roi_w × roi_h` (`fixed`: the model's static
    /// input size, if it has one).
    pub fn near_input_size(&self, roi_w: u32, roi_h: u32, fixed: Option<(u32, u32)>) -> (u32, u32) {
        if self.roi_shaped_input {
            crate::roi::input_size_for_roi(roi_w, roi_h, self.max_input_width, self.max_input_height, fixed)
        } else {
            fixed.unwrap_or((self.max_input_width, self.max_input_width))
        }
    }

    /// The road classes of `classes`.
    pub fn road_class_filter(&self) -> Vec<RoadClass> {
        self.classes.iter().filter_map(|c| labels::road_class_named(c)).collect()
    }
}

/// The output layouts the decoder reads (`[model] head`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Head {
    /// `[1, 4 + classes, anchors]`: cx, cy, w, h in input pixels, then sigmoid class scores.
    #[default]
    Ultralytics,
}

fn road_class_list() -> String {
    RoadClass::ALL.iter().map(|c| c.name()).collect::<Vec<_>>().join(", ")
}

#[derive(Debug, thiserror::Error)]
pub enum DetectError {
    #[error(
        "ONNX Runtime library not found: set `runtime.onnxruntime_library` in the config or ORT_DYLIB_PATH \
         to libonnxruntime.so.1.* (on a development machine: `pip install onnxruntime`, then \
         export ORT_DYLIB_PATH=$(python3 -c 'import onnxruntime,glob,os; print(glob.glob(os.path.dirname(onnxruntime.__file__)+\"/capi/libonnxruntime.so.*\")[0])'); \
         on the Jetson: JetPack's onnxruntime-gpu)"
    )]
    NoLibrary,
    #[error("ONNX Runtime library {path}: {why}")]
    Library { path: PathBuf, why: String },
    #[error("model {path}: {why}")]
    Model { path: PathBuf, why: String },
    #[error("inference: {0}")]
    Run(String),
    #[error("decode: {0}")]
    Decode(#[from] decode::DecodeError),
}

static ENVIRONMENT: OnceLock<Result<(PathBuf, ort::environment::Environment), String>> = OnceLock::new();

/// Loads the ONNX Runtime shared library once per process (config path, else ORT_DYLIB_PATH).
pub fn init_runtime(configured: Option<&Path>) -> Result<&'static ort::environment::Environment, DetectError> {
    let path = match configured.map(Path::to_path_buf).or_else(|| std::env::var_os("ORT_DYLIB_PATH").map(PathBuf::from))
    {
        Some(p) => p,
        None => return Err(DetectError::NoLibrary),
    };
    let entry = ENVIRONMENT.get_or_init(|| {
        if !path.is_file() {
            return Err(format!("no such file {}", path.display()));
        }
        // ORT 1.32 writes a usage cache under ~/.cache on every run unless ORT_DISABLE_TELEMETRY
        // is set. This runs on a worker thread, where changing the environment is unsound, so
        // the `polecam` binary sets it in `main` before it starts any thread; a library user
        // sets it itself (scripts/test.sh does).
        let builder = ort::init_from(&path).map_err(|e| e.to_string())?;
        let env = builder.with_name("polecam").with_telemetry(false).build().map_err(|e| e.to_string())?;
        Ok((path.clone(), env))
    });
    match entry {
        Ok((_, env)) => Ok(env),
        Err(why) => Err(DetectError::Library { path, why: why.clone() }),
    }
}

/// The execution provider that is running, and why the preferred ones are not.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ProviderChoice {
    pub active: String,
    pub skipped: Vec<(String, String)>,
}

impl ProviderChoice {
    pub fn summary(&self) -> String {
        let skipped: Vec<String> = self.skipped.iter().map(|(n, why)| format!("{n}: {why}")).collect();
        if skipped.is_empty() {
            format!("execution provider {}", self.active)
        } else {
            format!("execution provider {} ({})", self.active, skipped.join("; "))
        }
    }
    /// Whether a more preferred provider than the active one failed (health: degraded).
    pub fn fell_back(&self) -> bool {
        !self.skipped.is_empty()
    }
}

/// A loaded model with its session and what its input accepts.
pub struct Detector {
    session: Session,
    input_name: String,
    /// (width, height) when the model's input H/W are fixed.
    pub fixed_input: Option<(u32, u32)>,
    /// Training size from the Ultralytics metadata (`imgsz`), for square letterboxing.
    pub default_input: (u32, u32),
    pub providers: ProviderChoice,
    pub model_path: PathBuf,
    pub num_classes: Option<usize>,
    /// The model's own labels (Ultralytics' `names` metadata), as written.
    pub metadata_names: Option<String>,
    output_shape: Vec<i64>,
}

impl Detector {
    pub fn load(model_path: &Path, cfg: &ModelConfig, library: Option<&Path>) -> Result<Self, DetectError> {
        let env = init_runtime(library)?;
        let merr = |why: String| DetectError::Model { path: model_path.to_owned(), why };
        if !model_path.is_file() {
            return Err(merr("no such file".into()));
        }
        let mut builder = Session::builder(env).map_err(|e| merr(e.to_string()))?;
        builder = builder.with_intra_threads(cfg.intra_threads).map_err(|e| merr(e.to_string()))?;
        builder = builder.with_inter_threads(1).map_err(|e| merr(e.to_string()))?;
        let mut skipped = Vec::new();
        let mut active = "cpu".to_string();
        for name in &cfg.execution_providers {
            let (available, dispatch) = match name.as_str() {
                "tensorrt" => {
                    let mut trt = ep::TensorRT::default().with_fp16(cfg.tensorrt_fp16);
                    if cfg.tensorrt_int8 {
                        trt = trt.with_int8(true);
                        if let Some(table) = &cfg.tensorrt_int8_calibration_table {
                            trt = trt
                                .with_int8_calibration_table_name(table)
                                .with_int8_use_native_calibration_table(false);
                        }
                    }
                    if let Some(dir) = &cfg.tensorrt_engine_cache {
                        trt = trt
                            .with_engine_cache(true)
                            .with_engine_cache_path(dir)
                            .with_timing_cache(true)
                            .with_timing_cache_path(dir);
                    }
                    (ep::TensorRT::is_available(), trt.build().error_on_failure())
                }
                "cuda" => (ep::CUDA::is_available(), ep::CUDA::default().build().error_on_failure()),
                _ => {
                    active = "cpu".into();
                    break;
                }
            };
            match available {
                Ok(true) => {}
                Ok(false) => {
                    skipped.push((name.clone(), "not built into this ONNX Runtime library".into()));
                    continue;
                }
                Err(e) => {
                    skipped.push((name.clone(), format!("availability check failed: {e}")));
                    continue;
                }
            }
            match builder.with_execution_providers([dispatch]) {
                Ok(b) => {
                    builder = b;
                    active = name.clone();
                    break;
                }
                Err(e) => {
                    skipped.push((name.clone(), format!("failed to start: {e}")));
                    builder = e.recover();
                }
            }
        }
        let session = builder.commit_from_file(model_path).map_err(|e| merr(e.to_string()))?;
        let providers = ProviderChoice { active, skipped };

        let input = session.inputs().first().ok_or_else(|| merr("model has no input".into()))?;
        let input_name = input.name().to_string();
        let fixed_input = match input.dtype() {
            ValueType::Tensor { shape, .. } if shape.len() == 4 => {
                if shape[1] != 3 {
                    return Err(merr(format!(
                        "input '{input_name}' has shape {:?}; expected [1, 3, H, W]",
                        &shape[..]
                    )));
                }
                (shape[2] > 0 && shape[3] > 0).then(|| (shape[3] as u32, shape[2] as u32))
            }
            other => {
                return Err(merr(format!("input '{input_name}' is {other:?}; expected a float tensor [1, 3, H, W]")))
            }
        };
        let meta = |key: &str| session.metadata().ok().and_then(|m| m.custom(key));
        let meta_imgsz = meta("imgsz").and_then(|s| parse_imgsz(&s));
        let metadata_names = meta("names");
        // An end-to-end export (NMS inside the graph, `[1, 300, 6]`) is not the layout
        // `head = "ultralytics"` reads.
        if meta("end2end").is_some_and(|v| v.eq_ignore_ascii_case("true")) {
            return Err(merr("an end-to-end (NMS-free) export; model.head = \"ultralytics\" reads the [1, 4 + classes, anchors] head: export with end2end=False".into()));
        }
        let num_classes = session.outputs().first().and_then(|o| match o.dtype() {
            ValueType::Tensor { shape, .. } if shape.len() == 3 && shape[1] > 4 => Some(shape[1] as usize - 4),
            _ => None,
        });
        Ok(Self {
            session,
            input_name,
            fixed_input,
            default_input: fixed_input.or(meta_imgsz).unwrap_or((640, 640)),
            providers,
            model_path: model_path.to_owned(),
            num_classes,
            metadata_names,
            output_shape: Vec::with_capacity(3),
        })
    }

    /// Runs the model on an NCHW input and hands the raw output and its shape to `f`.
    pub fn infer<R>(
        &mut self,
        input: &[f32],
        shape: [usize; 4],
        f: impl FnOnce(&[f32], &[i64]) -> R,
    ) -> Result<R, DetectError> {
        let tensor = TensorRef::from_array_view((shape, input)).map_err(|e| DetectError::Run(e.to_string()))?;
        let outputs = self
            .session
            .run(ort::inputs![self.input_name.as_str() => tensor])
            .map_err(|e| DetectError::Run(e.to_string()))?;
        let (out_shape, data) = outputs[0].try_extract_tensor::<f32>().map_err(|e| DetectError::Run(e.to_string()))?;
        self.output_shape.clear();
        self.output_shape.extend_from_slice(out_shape);
        Ok(f(data, &self.output_shape))
    }
}

/// Ultralytics writes `imgsz` as "[640, 640]" (H, W).
fn parse_imgsz(s: &str) -> Option<(u32, u32)> {
    let nums: Vec<u32> =
        s.trim_matches(|c| c == '[' || c == ']').split(',').filter_map(|t| t.trim().parse().ok()).collect();
    match nums[..] {
        [h, w] => Some((w, h)),
        [s] => Some((s, s)),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn imgsz_metadata() {
        assert_eq!(super::parse_imgsz("[384, 640]"), Some((640, 384)));
        assert_eq!(super::parse_imgsz("640"), Some((640, 640)));
        assert_eq!(super::parse_imgsz("x"), None);
    }
}
