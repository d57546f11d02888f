//! The detector: an ONNX Runtime session (through `ort`, library loaded at run time) with
//! execution providers chosen by config in order of preference (TensorRT → CUDA → CPU).
//! Which provider is active, and why the others were skipped, is logged once and kept for
//! health output.

pub mod decode;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ort::ep::{self, ExecutionProvider as _};
use ort::session::Session;
use ort::value::{TensorRef, ValueType};

pub use decode::Decoder;

use crate::config::ModelConfig;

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
    let path = match configured.map(Path::to_path_buf).or_else(|| std::env::var_os("ORT_DYLIB_PATH").map(PathBuf::from)) {
        Some(p) => p,
        None => return Err(DetectError::NoLibrary),
    };
    let entry = ENVIRONMENT.get_or_init(|| {
        if !path.is_file() {
            return Err(format!("no such file {}", path.display()));
        }
        // ORT 1.32 writes a usage cache under ~/.cache on every run unless told not to.
        if std::env::var_os("ORT_DISABLE_TELEMETRY").is_none() {
            // SAFETY: called before any thread of ours reads the environment (first detector).
            unsafe { std::env::set_var("ORT_DISABLE_TELEMETRY", "1") };
        }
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
                    if let Some(dir) = &cfg.tensorrt_engine_cache {
                        trt = trt.with_engine_cache(true).with_engine_cache_path(dir).with_timing_cache(true).with_timing_cache_path(dir);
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
                    return Err(merr(format!("input '{input_name}' has shape {:?}; expected [1, 3, H, W]", &shape[..])));
                }
                (shape[2] > 0 && shape[3] > 0).then(|| (shape[3] as u32, shape[2] as u32))
            }
            other => return Err(merr(format!("input '{input_name}' is {other:?}; expected a float tensor [1, 3, H, W]"))),
        };
        let meta_imgsz = session.metadata().ok().and_then(|m| m.custom("imgsz")).and_then(|s| parse_imgsz(&s));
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
            output_shape: Vec::with_capacity(3),
        })
    }

    /// Runs the model on an NCHW input and hands the raw output and its shape to `f`.
    pub fn infer<R>(&mut self, input: &[f32], shape: [usize; 4], f: impl FnOnce(&[f32], &[i64]) -> R) -> Result<R, DetectError> {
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
    let nums: Vec<u32> = s.trim_matches(|c| c == '[' || c == ']').split(',').filter_map(|t| t.trim().parse().ok()).collect();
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
