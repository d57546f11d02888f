//! `polecam model quantize` and `polecam model evaluate`: a site's model workflow — INT8 from its
//! own footage, and every candidate compared on the same frames and scenes before one is
//! deployed.
//!
//! Both feed the models the product's own inputs: the frames go through [`CameraPath`]'s
//! preprocessing (the configured cameras' ROI letterbox and far-field tiles with `--config`,
//! else the whole frame at `model.max_input_width`), so the calibration sees, and the timing
//! measures, what the appliance runs.

use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{anyhow, bail, Context};
use opencv::prelude::*;
use opencv::{core as cv_core, imgcodecs, videoio};

use polecam::config::Config;
use polecam::detect::ModelConfig;
use polecam::pipeline::{CameraPath, InputSizing};
use polecam::track::{IdAllocator, TrackerConfig};
use polecam::types::Detection;

/// The quantizer, embedded so that an installed binary carries it (run with [`polecam::assets::python`]).
const QUANTIZE_PY: &str = include_str!("../../models/quantize.py");

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: ModelCommand,
}

#[derive(clap::Subcommand)]
enum ModelCommand {
    /// Static INT8 (QDQ) of an FP32 model from frames of the site's own footage; writes the
    /// model, its metadata (OUT.json) and TensorRT's calibration table.
    Quantize(QuantizeArgs),
    /// Compare models on the same real footage (agreement with a reference, inference rate at
    /// the product's inputs) and, with --accuracy, on the ground-truth accuracy bench.
    Evaluate(EvaluateArgs),
}

#[derive(clap::Args)]
pub struct QuantizeArgs {
    /// The FP32 ONNX model (Ultralytics layout).
    #[arg(long)]
    model: PathBuf,
    /// Footage to calibrate on: image files, videos, `polecam run --record` recordings (.mcap),
    /// or folders of them; frames are sampled evenly across all of it.
    #[arg(long, required = true, num_args = 1..)]
    frames: Vec<PathBuf>,
    #[arg(long)]
    out: PathBuf,
    /// The site's config: its cameras' ROI and far-field inputs (else the whole frame).
    #[arg(long)]
    config: Option<PathBuf>,
    /// auto (each of minmax, minmax-moving-average, entropy, percentile, the best agreement
    /// with the FP32 model on the hold-back frames), or one of them.
    #[arg(long, default_value = "auto")]
    method: String,
    /// Frames to calibrate on.
    #[arg(long, default_value_t = 32)]
    calibration_frames: usize,
    /// Further frames, not calibrated on, that choose the method.
    #[arg(long, default_value_t = 16)]
    holdback_frames: usize,
    /// libonnxruntime.so.1.* (else ORT_DYLIB_PATH).
    #[arg(long)]
    onnxruntime_library: Option<PathBuf>,
}

#[derive(clap::Args)]
pub struct EvaluateArgs {
    /// The candidates (ONNX, Ultralytics layout).
    #[arg(required = true, num_args = 1..)]
    models: Vec<PathBuf>,
    /// Agreement is measured against this model's detections (default: the first candidate).
    #[arg(long)]
    reference: Option<PathBuf>,
    /// Real footage (images, videos, recordings or folders; default: the shared videos).
    #[arg(long, num_args = 1..)]
    footage: Vec<PathBuf>,
    /// Frames sampled evenly across the footage.
    #[arg(long, default_value_t = 24)]
    frames: usize,
    /// The site's config: its first camera's ROI and far-field inputs (else the whole frame).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Also score each candidate on the ground-truth accuracy bench (bench/accuracy/run.py,
    /// the product's `roi-640-far` layout on the rendered drive-by scenes; minutes per model).
    #[arg(long)]
    accuracy: bool,
    /// The accuracy bench's scenes.
    #[arg(long, default_value = "0,1,2")]
    scenes: String,
    /// The accuracy bench's layout (bench/accuracy/run.py's variant).
    #[arg(long, default_value = "roi-640-far")]
    variant: String,
    /// Print one JSON object (the last line) as well as the table.
    #[arg(long)]
    json: bool,
    /// libonnxruntime.so.1.* (else ORT_DYLIB_PATH).
    #[arg(long)]
    onnxruntime_library: Option<PathBuf>,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    match a.command {
        ModelCommand::Quantize(q) => quantize(q),
        ModelCommand::Evaluate(e) => evaluate(e),
    }
}

// ---------------------------------------------------------------------------------------------
// Footage: frames sampled evenly across images, videos and recordings.

/// One source of frames and how many it holds.
enum Source {
    Image(PathBuf),
    Video(PathBuf, usize),
    Recording(PathBuf, Vec<(String, u64, Vec<u8>)>),
}

impl Source {
    fn frames(&self) -> usize {
        match self {
            Self::Image(_) => 1,
            Self::Video(_, n) => *n,
            Self::Recording(_, images) => images.len(),
        }
    }
}

const IMAGE_EXT: &[&str] = &["jpg", "jpeg", "png", "bmp"];
const VIDEO_EXT: &[&str] = &["mp4", "mkv", "avi", "mov", "webm"];

fn sources(paths: &[PathBuf]) -> anyhow::Result<Vec<Source>> {
    let mut files = Vec::new();
    for p in paths {
        if p.is_dir() {
            let mut in_dir: Vec<PathBuf> = std::fs::read_dir(p)
                .with_context(|| format!("{}", p.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .collect();
            in_dir.sort();
            files.extend(in_dir.into_iter().filter(|f| f.is_file()));
        } else if p.is_file() {
            files.push(p.clone());
        } else {
            bail!("{}: no such file or folder", p.display());
        }
    }
    let mut out = Vec::new();
    for f in files {
        let ext = f.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
        if IMAGE_EXT.contains(&ext.as_str()) {
            out.push(Source::Image(f));
        } else if VIDEO_EXT.contains(&ext.as_str()) {
            let cap = videoio::VideoCapture::from_file(f.to_string_lossy().into_owned(), videoio::CAP_ANY)
                .with_context(|| format!("{}", f.display()))?;
            if !cap.is_opened().unwrap_or(false) {
                bail!("{}: OpenCV cannot open this video", f.display());
            }
            let n = cap.get(videoio::CAP_PROP_FRAME_COUNT).unwrap_or(0.0).max(0.0) as usize;
            out.push(Source::Video(f, n));
        } else if ext == "mcap" {
            let images = polecam::pipeline::replay::recorded_images(&f)?;
            out.push(Source::Recording(f, images));
        }
    }
    if out.iter().map(Source::frames).sum::<usize>() == 0 {
        bail!(
            "{}: no frames (images .jpg/.png, videos .mp4/.mkv/.avi/.mov, recordings .mcap)",
            paths.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
        );
    }
    Ok(out)
}

/// `n` frames evenly spaced over the footage's frames (all sources end to end), each with a
/// label (file and frame), in order; `phase` (0..1) places each sample within its share
/// (quantize takes the middle, evaluate the first quarter: never the same frames).
fn sample_frames(paths: &[PathBuf], n: usize, phase: f64) -> anyhow::Result<Vec<(String, cv_core::Mat)>> {
    let srcs = sources(paths)?;
    let total: usize = srcs.iter().map(Source::frames).sum();
    let n = n.min(total).max(1);
    // The k-th sample at `phase` of its share: frame (k + phase) · total / n.
    let picks: Vec<usize> = (0..n).map(|k| ((k as f64 + phase) * total as f64 / n as f64) as usize).collect();
    let mut out = Vec::with_capacity(n);
    let mut offset = 0;
    for s in &srcs {
        let here: Vec<usize> =
            picks.iter().filter(|&&p| p >= offset && p < offset + s.frames()).map(|p| p - offset).collect();
        offset += s.frames();
        if here.is_empty() {
            continue;
        }
        match s {
            Source::Image(p) => {
                let m = imgcodecs::imread(p.to_string_lossy().into_owned(), imgcodecs::IMREAD_COLOR)?;
                if m.empty() {
                    bail!("{}: not a readable image", p.display());
                }
                out.push((p.display().to_string(), m));
            }
            Source::Video(p, _) => {
                let mut cap = videoio::VideoCapture::from_file(p.to_string_lossy().into_owned(), videoio::CAP_ANY)?;
                for i in here {
                    cap.set(videoio::CAP_PROP_POS_FRAMES, i as f64)?;
                    let mut m = cv_core::Mat::default();
                    if cap.read(&mut m)? && !m.empty() {
                        out.push((format!("{}#{i}", p.display()), m));
                    } else {
                        eprintln!("warning: {}: frame {i} could not be read; skipped", p.display());
                    }
                }
            }
            Source::Recording(p, images) => {
                for i in here {
                    let (camera, ns, bytes) = &images[i];
                    let m = imgcodecs::imdecode(&cv_core::Vector::<u8>::from_slice(bytes), imgcodecs::IMREAD_COLOR)?;
                    if m.empty() {
                        eprintln!("warning: {}: image {i} of camera '{camera}' does not decode; skipped", p.display());
                        continue;
                    }
                    out.push((format!("{}:{camera}@{ns}", p.display()), m));
                }
            }
        }
    }
    Ok(out)
}

fn bgr(m: &cv_core::Mat, label: &str) -> anyhow::Result<(Vec<u8>, u32, u32)> {
    let bytes = polecam::capture::frame_bytes(m).ok_or_else(|| anyhow!("{label}: not an 8-bit colour image"))?;
    Ok((bytes.to_vec(), m.cols() as u32, m.rows() as u32))
}

/// The camera paths that build the product's inputs for `model`: one per configured camera
/// (its ROI and far field), or one over the whole frame.
fn input_paths(
    model: &Path,
    config: Option<&Path>,
    library: Option<&Path>,
    intra_threads: usize,
) -> anyhow::Result<Vec<CameraPath>> {
    match config {
        Some(cfg_path) => {
            let mut cfg = Config::load(cfg_path)?;
            cfg.model.path = model.display().to_string();
            cfg.model.execution_providers = vec!["cpu".into()];
            cfg.model.intra_threads = intra_threads;
            if let Some(l) = library {
                cfg.runtime.onnxruntime_library = Some(l.display().to_string());
            }
            let ids = IdAllocator::shared();
            cfg.cameras.iter().map(|cam| CameraPath::for_camera(&cfg, cam, ids.clone())).collect()
        }
        None => {
            // Vehicles and people (what the site's filter keeps and the privacy mask needs).
            let mcfg = ModelConfig { execution_providers: vec!["cpu".into()], intra_threads, ..ModelConfig::default() };
            Ok(vec![CameraPath::new(
                "model",
                model,
                &mcfg,
                library,
                &TrackerConfig::default(),
                IdAllocator::shared(),
                None,
                InputSizing::Config,
            )?])
        }
    }
}

// ---------------------------------------------------------------------------------------------
// quantize

fn quantize(a: QuantizeArgs) -> anyhow::Result<()> {
    const METHODS: &[&str] = &["auto", "minmax", "minmax-moving-average", "entropy", "percentile"];
    if !METHODS.contains(&a.method.as_str()) {
        bail!("--method {}: one of {}", a.method, METHODS.join(", "));
    }
    if a.calibration_frames == 0 {
        bail!("--calibration-frames must be at least 1");
    }
    if !a.model.is_file() {
        bail!("--model {}: no such file", a.model.display());
    }
    let frames = sample_frames(&a.frames, a.calibration_frames + a.holdback_frames, 0.5)?;
    let mut paths = input_paths(&a.model, a.config.as_deref(), a.onnxruntime_library.as_deref(), 1)?;
    let work = WorkDir::new()?;
    // Every other frame is held back (up to --holdback-frames), so both sets span the footage.
    let holdback_every =
        if a.holdback_frames == 0 { usize::MAX } else { (frames.len() / a.holdback_frames.min(frames.len())).max(2) };
    let (mut tensors, mut held) = (Vec::new(), 0);
    for (k, (label, m)) in frames.iter().enumerate() {
        let (bytes, w, h) = bgr(m, label)?;
        let split = if held < a.holdback_frames && k % holdback_every == holdback_every - 1 {
            held += 1;
            "holdback"
        } else {
            "calibration"
        };
        for path in paths.iter_mut() {
            let (input, shape) = match path.preprocess(&bytes, w, h) {
                Ok(x) => x,
                Err(e) => {
                    eprintln!("warning: {label}: {e}; frame skipped for this camera's input");
                    continue;
                }
            };
            let file = format!("{:04}.f32", tensors.len());
            let mut f = std::io::BufWriter::new(std::fs::File::create(work.path().join(&file))?);
            for v in input {
                f.write_all(&v.to_le_bytes())?;
            }
            f.flush()?;
            tensors.push(serde_json::json!({ "file": file, "shape": shape, "source": label, "split": split }));
        }
    }
    let manifest = work.path().join("manifest.json");
    let frames_from: Vec<String> = a.frames.iter().map(|p| p.display().to_string()).collect();
    std::fs::write(
        &manifest,
        serde_json::to_vec_pretty(&serde_json::json!({ "tensors": tensors, "frames_from": frames_from }))?,
    )?;
    let script = work.path().join("quantize.py");
    std::fs::write(&script, QUANTIZE_PY)?;
    let python = polecam::assets::python();
    eprintln!(
        "quantizing {} on {} inputs ({} held back) with {} ...",
        a.model.display(),
        tensors.len(),
        tensors.iter().filter(|t| t["split"] == "holdback").count(),
        python.display()
    );
    let out = Command::new(&python)
        .arg(&script)
        .args([
            "--manifest",
            &manifest.to_string_lossy(),
            "--model",
            &a.model.to_string_lossy(),
            "--out",
            &a.out.to_string_lossy(),
            "--method",
            &a.method,
        ])
        .stderr(std::process::Stdio::inherit())
        .output()
        .with_context(|| {
            format!("running {} (set POLECAM_PYTHON, or run bash scripts/setup.sh for .venv)", python.display())
        })?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    for line in stdout.lines() {
        if let Ok(v) = serde_json::from_str::<serde_json::Value>(line) {
            if let Some(c) = v.get("candidate") {
                eprintln!(
                    "  {:22} agreement with FP32 on the hold-back inputs: recall {} precision {} F1 {} ({} s)",
                    c["method"].as_str().unwrap_or("?"),
                    fmt3(&c["recall_vs_fp32"]),
                    fmt3(&c["precision_vs_fp32"]),
                    fmt3(&c["f1_vs_fp32"]),
                    c["seconds"]
                );
            }
        }
    }
    if !out.status.success() {
        bail!("the quantizer failed ({}); its messages are above", out.status);
    }
    println!("{}", stdout.lines().last().unwrap_or(""));
    eprintln!("wrote {0} and {0}.json (metadata), {0}.calibration.flatbuffers (TensorRT INT8: model.tensorrt_int8_calibration_table)", a.out.display());
    Ok(())
}

/// A temporary folder for the calibration tensors, removed when dropped.
struct WorkDir(PathBuf);

impl WorkDir {
    fn new() -> anyhow::Result<Self> {
        let dir = std::env::temp_dir().join(format!(
            "polecam-quantize-{}-{}",
            std::process::id(),
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos())
        ));
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("a temporary folder for the calibration tensors ({})", dir.display()))?;
        Ok(Self(dir))
    }
    fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for WorkDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn fmt3(v: &serde_json::Value) -> String {
    v.as_f64().map_or("-".into(), |x| format!("{x:.3}"))
}

// ---------------------------------------------------------------------------------------------
// evaluate

/// Box-size classes of COCO (frame pixels², the detected box's area).
fn size_class(d: &Detection) -> &'static str {
    let area = (d.bbox.x2 - d.bbox.x1) * (d.bbox.y2 - d.bbox.y1);
    if area < 32.0 * 32.0 {
        "small"
    } else if area < 96.0 * 96.0 {
        "medium"
    } else {
        "large"
    }
}

#[derive(Default, Clone, serde::Serialize)]
struct Agreement {
    reference: usize,
    candidate: usize,
    matched: usize,
}

impl Agreement {
    fn recall(&self) -> Option<f64> {
        (self.reference > 0).then(|| self.matched as f64 / self.reference as f64)
    }
    fn precision(&self) -> Option<f64> {
        (self.candidate > 0).then(|| self.matched as f64 / self.candidate as f64)
    }
}

/// Greedy one-to-one matches, highest IoU first: same class, IoU ≥ 0.5. Per reference box:
/// matched or not.
fn match_boxes(reference: &[Detection], candidate: &[Detection]) -> Vec<bool> {
    let mut pairs: Vec<(f32, usize, usize)> = Vec::new();
    for (i, r) in reference.iter().enumerate() {
        for (j, c) in candidate.iter().enumerate() {
            let iou = r.bbox.iou(&c.bbox);
            if r.class_id == c.class_id && iou >= 0.5 {
                pairs.push((iou, i, j));
            }
        }
    }
    pairs.sort_by(|a, b| b.0.total_cmp(&a.0));
    let (mut r_used, mut c_used) = (vec![false; reference.len()], vec![false; candidate.len()]);
    for (_, i, j) in pairs {
        if !r_used[i] && !c_used[j] {
            (r_used[i], c_used[j]) = (true, true);
        }
    }
    r_used
}

#[derive(serde::Serialize)]
struct ModelResult {
    model: String,
    detections: usize,
    detects_nothing: bool,
    input: String,
    inference_ms_median: f64,
    inference_rate_hz: f64,
    rate_vs_reference: f64,
    agreement: Agreement,
    agreement_by_class: BTreeMap<String, Agreement>,
    agreement_by_size: BTreeMap<String, Agreement>,
    accuracy: Option<serde_json::Value>,
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        f64::NAN
    } else {
        v[v.len() / 2]
    }
}

/// Every frame through `model` at the product's input: detections per frame (frame pixels),
/// median inference ms, the input size.
fn detect_all(
    model: &Path,
    frames: &[(String, Vec<u8>, u32, u32)],
    a: &EvaluateArgs,
) -> anyhow::Result<(Vec<Vec<Detection>>, f64, String)> {
    let mut paths = input_paths(model, a.config.as_deref(), a.onnxruntime_library.as_deref(), 1)?;
    let path = paths.first_mut().ok_or_else(|| anyhow!("--config: no camera"))?;
    let (mut dets, mut times) = (Vec::with_capacity(frames.len()), Vec::with_capacity(frames.len()));
    // One warm-up inference (ONNX Runtime's first run allocates).
    if let Some((label, bytes, w, h)) = frames.first() {
        path.detect(bytes, *w, *h).map_err(|e| anyhow!("{label}: {e}"))?;
    }
    for (label, bytes, w, h) in frames {
        let t = path.detect(bytes, *w, *h).map_err(|e| anyhow!("{label}: {e}"))?;
        times.push(t.inference_ms);
        dets.push(path.detections().to_vec());
    }
    let input = path.input_size().map_or("?".into(), |(w, h)| format!("{w}x{h}"));
    Ok((dets, median(&mut times), input))
}

/// The accuracy bench on one model: its JSON summary of the variant.
fn accuracy_bench(model: &Path, a: &EvaluateArgs) -> anyhow::Result<serde_json::Value> {
    let repo = polecam::assets::repo_dir();
    let script = repo.join("bench/accuracy/run.py");
    if !script.is_file() {
        bail!("--accuracy needs the repository's bench/accuracy/run.py (not found under {})", repo.display());
    }
    let model_abs = std::fs::canonicalize(model).with_context(|| format!("{}", model.display()))?;
    let out = Command::new(polecam::assets::python())
        .arg(&script)
        .args(["--json", "--scenes", &a.scenes, "--variants", &a.variant, "--model", &model_abs.to_string_lossy()])
        .current_dir(&repo)
        .stderr(std::process::Stdio::inherit())
        .output()
        .with_context(|| format!("running {}", script.display()))?;
    if !out.status.success() {
        bail!("accuracy bench on {} failed ({})", model.display(), out.status);
    }
    let last = String::from_utf8_lossy(&out.stdout).lines().last().unwrap_or("").to_string();
    let v: serde_json::Value = serde_json::from_str(&last)
        .with_context(|| format!("accuracy bench on {}: its last line is not JSON", model.display()))?;
    Ok(v["variants"][&a.variant].clone())
}

fn evaluate(a: EvaluateArgs) -> anyhow::Result<()> {
    for m in a.models.iter().chain(a.reference.iter()) {
        if !m.is_file() {
            bail!("{}: no such model file", m.display());
        }
    }
    let footage = if a.footage.is_empty() { vec![polecam::assets::default_footage_dir()] } else { a.footage.clone() };
    let frames: Vec<(String, Vec<u8>, u32, u32)> = sample_frames(&footage, a.frames, 0.25)?
        .into_iter()
        .map(|(label, m)| bgr(&m, &label).map(|(b, w, h)| (label, b, w, h)))
        .collect::<anyhow::Result<_>>()?;
    let reference = a.reference.clone().unwrap_or_else(|| a.models[0].clone());
    eprintln!(
        "reference {} on {} frames of {}",
        reference.display(),
        frames.len(),
        footage.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
    );
    let (ref_dets, ref_ms, _) = detect_all(&reference, &frames, &a)?;
    let ref_total: usize = ref_dets.iter().map(Vec::len).sum();
    let mut results = Vec::new();
    for model in &a.models {
        let (dets, ms, input) = if *model == reference {
            (ref_dets.clone(), ref_ms, detect_all(model, &frames[..1], &a)?.2)
        } else {
            detect_all(model, &frames, &a)?
        };
        let (mut all, mut by_class, mut by_size) =
            (Agreement::default(), BTreeMap::<String, Agreement>::new(), BTreeMap::<String, Agreement>::new());
        for (r, c) in ref_dets.iter().zip(&dets) {
            let matched = match_boxes(r, c);
            all.reference += r.len();
            all.candidate += c.len();
            all.matched += matched.iter().filter(|&&m| m).count();
            for (d, m) in r.iter().zip(&matched) {
                for (map, key) in [(&mut by_class, d.label.to_string()), (&mut by_size, size_class(d).to_string())] {
                    let e = map.entry(key).or_default();
                    e.reference += 1;
                    e.matched += *m as usize;
                }
            }
            for d in c {
                by_class.entry(d.label.to_string()).or_default().candidate += 1;
                by_size.entry(size_class(d).to_string()).or_default().candidate += 1;
            }
        }
        let detections: usize = dets.iter().map(Vec::len).sum();
        // A model that finds nothing where the reference finds vehicles is not scored: its
        // figures would say "no vehicles", not "this model is worse" (random weights time an
        // architecture; they detect nothing).
        let detects_nothing = detections == 0 && ref_total > 0;
        let accuracy = if a.accuracy && !detects_nothing { Some(accuracy_bench(model, &a)?) } else { None };
        results.push(ModelResult {
            model: model.display().to_string(),
            detections,
            detects_nothing,
            input,
            inference_ms_median: (ms * 100.0).round() / 100.0,
            inference_rate_hz: (1000.0 / ms * 10.0).round() / 10.0,
            rate_vs_reference: (ref_ms / ms * 100.0).round() / 100.0,
            agreement: all,
            agreement_by_class: by_class,
            agreement_by_size: by_size,
            accuracy,
        });
    }
    print_table(&results, &reference);
    if a.json {
        println!(
            "{}",
            serde_json::json!({ "reference": reference.display().to_string(), "frames": frames.len(), "models": results })
        );
    }
    Ok(())
}

fn print_table(results: &[ModelResult], reference: &Path) {
    let f = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.3}"));
    let acc = |r: &ModelResult, k: &str| {
        r.accuracy.as_ref().and_then(|v| v.get(k)).map_or("-".to_string(), |v| v.to_string())
    };
    println!("reference for agreement: {}\n", reference.display());
    println!("| model | input | inference ms | rate × ref | detections | agreement recall / precision | small / medium / large recall | recall 0-40 / 40-80 / 80-120 m | recall 0-80 m | first detection m | distance p95 40-80 % | speed MAE km/h | confidence coverage |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for r in results {
        let name = Path::new(&r.model).file_name().map_or(r.model.clone(), |n| n.to_string_lossy().into_owned());
        if r.detects_nothing {
            println!("| {name} | {} | {:.1} | {:.2} | 0 | detects nothing on the footage (random weights?): timing only, not scored | - | - | - | - | - | - | - |", r.input, r.inference_ms_median, r.rate_vs_reference);
            continue;
        }
        let size = |k: &str| f(r.agreement_by_size.get(k).and_then(Agreement::recall));
        println!(
            "| {name} | {} | {:.1} | {:.2} | {} | {} / {} | {} / {} / {} | {} / {} / {} | {} | {} | {} | {} | {} |",
            r.input,
            r.inference_ms_median,
            r.rate_vs_reference,
            r.detections,
            f(r.agreement.recall()),
            f(r.agreement.precision()),
            size("small"),
            size("medium"),
            size("large"),
            acc(r, "recall_0_40"),
            acc(r, "recall_40_80"),
            acc(r, "recall_80_120"),
            acc(r, "recall_0_80"),
            acc(r, "first_detection_m"),
            acc(r, "distance_p95_pct_40_80"),
            acc(r, "speed_mae_kmh"),
            acc(r, "confidence_coverage")
        );
    }
    println!("\nby class (agreement recall / precision against the reference):");
    for r in results.iter().filter(|r| !r.detects_nothing) {
        let parts: Vec<String> = r
            .agreement_by_class
            .iter()
            .filter(|(_, a)| a.reference + a.candidate > 0)
            .map(|(k, a)| format!("{k} {} / {} (n={})", f(a.recall()), f(a.precision()), a.reference))
            .collect();
        println!(
            "  {}: {}",
            Path::new(&r.model).file_name().map_or(r.model.clone(), |n| n.to_string_lossy().into_owned()),
            parts.join(", ")
        );
    }
}
