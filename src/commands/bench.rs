//! `polecam bench`: the real pipeline as fast as the sources allow, against the ceiling of
//! the same ONNX Runtime session on the same prepared inputs, plus the ROI saving and the
//! object age at CPM send. Measured, never asserted: figures go to bench/RESULTS.md.

use std::net::UdpSocket;
use std::time::Instant;

use anyhow::{anyhow, Context};
use opencv::prelude::*;
use serde_json::json;

use polecam::capture;
use polecam::config::Config;
use polecam::detect::Detector;
use polecam::pipeline::{self, RunOptions, RunReport};
use polecam::roi::{input_size_for_roi, Preprocessor, Rect};
use polecam::samples::{percentile, Samples, Stage, StageTimes};

pub struct BenchOptions {
    /// Frames per stream in the throughput runs.
    pub frames: u64,
    /// Frames (per camera) whose inputs the inference-only run replays.
    pub inference_frames: usize,
    /// Seconds of real-time playback for the CPM object-age measurement (0 = skip).
    pub realtime_seconds: f64,
}

/// CPU seconds (user + system) and peak resident memory of this process, from /proc.
pub fn process_usage() -> (f64, u64) {
    let cpu = std::fs::read_to_string("/proc/self/stat")
        .ok()
        .and_then(|s| {
            // Fields after the ")" of the command name: utime is the 12th, stime the 13th.
            let rest = s.rsplit_once(')')?.1;
            let f: Vec<&str> = rest.split_whitespace().collect();
            let ticks = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
            Some(ticks / 100.0) // USER_HZ is 100 on Linux
        })
        .unwrap_or(f64::NAN);
    let peak_kib = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("VmHWM:"))?.split_whitespace().nth(1)?.parse::<u64>().ok())
        .unwrap_or(0);
    (cpu, peak_kib * 1024)
}

fn stage_json(times: &[&StageTimes]) -> serde_json::Value {
    let mut m = serde_json::Map::new();
    for st in Stage::ALL {
        let all = times.iter().flat_map(|t| t.get(st).values());
        let v: Vec<f64> = all.collect();
        let p = |q: f64| percentile(v.iter().copied(), q).map(|x| (x * 1000.0).round() / 1000.0);
        m.insert(st.name().into(), json!({"p50": p(50.0), "p95": p(95.0), "p99": p(99.0)}));
    }
    serde_json::Value::Object(m)
}

/// What the self-diagnosis costs beside the frame's own work, measured in the same run: its
/// mean time per frame (the moved check's comparison every 250 ms included) against the mean
/// of the frame's processing stages (ROI to projection, the diagnosis included).
fn diagnosis_cost(times: &StageTimes) -> serde_json::Value {
    let mean = |s: Stage| times.get(s).mean().unwrap_or(0.0);
    let work: f64 = [Stage::Roi, Stage::Inference, Stage::Decode, Stage::Track, Stage::Project, Stage::Diagnosis]
        .into_iter()
        .map(mean)
        .sum();
    let d = mean(Stage::Diagnosis);
    json!({
        "mean_ms": round3(d),
        "p99_ms": times.get(Stage::Diagnosis).percentile(99.0).map(round3),
        "frame_mean_ms": round3(work),
        "share_of_frame": (work > 0.0).then(|| (d / work * 1e4).round() / 1e4),
    })
}

/// Times the detector alone over prepared inputs; returns mean ms per run.
fn time_inference(
    detector: &mut Detector,
    inputs: &[Vec<f32>],
    shape: [usize; 4],
    rounds: usize,
) -> anyhow::Result<f64> {
    // Warm-up: the first runs allocate the session's buffers.
    for x in inputs.iter().take(3) {
        detector.infer(x, shape, |_, _| ())?;
    }
    let t = Instant::now();
    let mut n = 0usize;
    for _ in 0..rounds {
        for x in inputs {
            detector.infer(x, shape, |_, _| ())?;
            n += 1;
        }
    }
    Ok(t.elapsed().as_secs_f64() * 1e3 / n as f64)
}

/// Model inputs of several frames (NCHW f32 each) and their common shape.
type Inputs = (Vec<Vec<f32>>, [usize; 4]);

/// Reads up to `n` frames of a camera and prepares both the ROI-shaped input and the full
/// frame letterboxed to a square of `square` pixels.
fn prepared_inputs(cfg: &Config, cam: usize, n: usize, fixed: Option<(u32, u32)>) -> anyhow::Result<(Inputs, Inputs)> {
    let c = &cfg.cameras[cam];
    let mut src = capture::open_source(&c.source, |p| cfg.resolve(p))?;
    let mut mat = opencv::core::Mat::default();
    let (mut roi_inputs, mut full_inputs) = (Vec::new(), Vec::new());
    let mut pres: Option<(Preprocessor, Preprocessor)> = None;
    while roi_inputs.len() < n {
        if src.read(&mut mat)?.is_none() {
            break;
        }
        let (w, h) = (mat.cols() as u32, mat.rows() as u32);
        let bytes = capture::frame_bytes(&mat).ok_or_else(|| anyhow!("frame is not 8-bit BGR"))?;
        if pres.is_none() {
            let (iw, ih) = input_size_for_roi(
                c.roi.width,
                c.roi.height,
                cfg.model.max_input_width,
                cfg.model.max_input_height,
                fixed,
            );
            let sq = fixed.unwrap_or((cfg.model.max_input_width, cfg.model.max_input_width));
            pres = Some((
                Preprocessor::from_config(w, h, &c.roi, iw, ih)?,
                Preprocessor::new(w, h, Rect::full(w, h), &[], sq.0, sq.1)?,
            ));
        }
        let (roi, full) = pres.as_mut().expect("set above");
        roi.run(bytes)?;
        full.run(bytes)?;
        roi_inputs.push(roi.input().to_vec());
        full_inputs.push(full.input().to_vec());
    }
    let (roi, full) = pres.ok_or_else(|| anyhow!("camera '{}': no frames", c.name))?;
    Ok(((roi_inputs, roi.input_shape()), (full_inputs, full.input_shape())))
}

fn run_streams(
    cfg: &Config,
    cameras: Vec<String>,
    frames: u64,
    realtime: bool,
    obu: Option<String>,
) -> anyhow::Result<RunReport> {
    run_streams_recording(cfg, cameras, frames, realtime, obu, None)
}

fn run_streams_recording(
    cfg: &Config,
    cameras: Vec<String>,
    frames: u64,
    realtime: bool,
    obu: Option<String>,
    record: Option<&std::path::Path>,
) -> anyhow::Result<RunReport> {
    // Several runs in one process: no telemetry server (it would hold its port after the first).
    let mut cfg = cfg.clone();
    cfg.telemetry.listen = None;
    cfg.record.path = record.map(|p| p.display().to_string());
    pipeline::run(
        cfg,
        RunOptions {
            frames: Some(frames),
            realtime: Some(realtime),
            cameras,
            obu_url: obu,
            progress: false,
            ..Default::default()
        },
    )
}

pub fn run(cfg: &Config, opts: &BenchOptions) -> anyhow::Result<serde_json::Value> {
    let (cpu0, _) = process_usage();
    let wall0 = Instant::now();
    let names: Vec<String> = cfg.cameras.iter().map(|c| c.name.clone()).collect();

    // 1. Throughput: one stream, then all streams together, as fast as the sources allow.
    let one = run_streams(cfg, vec![names[0].clone()], opts.frames, false, None).context("1-stream run")?;
    let all = if names.len() > 1 {
        Some(run_streams(cfg, names.clone(), opts.frames, false, None).context("all-stream run")?)
    } else {
        None
    };
    let fps_one = one.cameras[0].times.fps().unwrap_or(f64::NAN);
    let per_stream_all: Vec<f64> =
        all.iter().flat_map(|r| r.cameras.iter().map(|c| c.times.fps().unwrap_or(f64::NAN))).collect();

    // 2. Ceiling: the same session on the same prepared inputs, and the full-frame letterbox.
    let mut detector = Detector::load(&cfg.model_path(), &cfg.model, cfg.onnxruntime_library().as_deref())?;
    let ((roi_in, roi_shape), (full_in, full_shape)) =
        prepared_inputs(cfg, 0, opts.inference_frames, detector.fixed_input)?;
    let roi_ms = time_inference(&mut detector, &roi_in, roi_shape, 2)?;
    let full_ms = time_inference(&mut detector, &full_in, full_shape, 2)?;
    let inference_only_fps = 1000.0 / roi_ms;
    let roi_saving = 1.0 - roi_ms / full_ms;

    // 3. Object age at CPM send: real-time playback, CPMs sent to a local UDP sink.
    let mut age = json!(null);
    let mut encode = json!(null);
    let mut recording = json!(null);
    if opts.realtime_seconds > 0.0 {
        let sink = UdpSocket::bind("127.0.0.1:0")?;
        let url = format!("udp://{}", sink.local_addr()?);
        let frames = (opts.realtime_seconds * 24.0).ceil() as u64;
        let rt = run_streams(cfg, names.clone(), frames, true, Some(url)).context("real-time run")?;
        let a = &rt.emit.recent_object_age_ms;
        let q = |v: &Samples, p: f64| v.percentile(p).map(|x| (x * 10.0).round() / 10.0);
        let (m, h) = (&rt.emit.recent_measurement_age_ms, &rt.emit.recent_prediction_horizon_ms);
        age = json!({
            "p50": q(a, 50.0), "p99": q(a, 99.0), "objects": a.len(), "cpms": rt.emit.cpms_sent,
            // The split: age of the last measurement at send (= the state's age for measured
            // objects), and the prediction horizon of the coasted ones.
            "measurement_age_p50": q(m, 50.0), "measurement_age_p99": q(m, 99.0),
            "coasted": rt.emit.objects_coasted, "withheld_speedless": rt.emit.objects_withheld, "prediction_horizon_p50": q(h, 50.0), "prediction_horizon_p99": q(h, 99.0),
        });
        let e = &rt.emit.encode_ms;
        encode = json!({"p50": q(e, 50.0), "p95": q(e, 95.0), "p99": q(e, 99.0)});
        recording = recording_cost(cfg, &names, frames)?;
    }
    let (cpu1, peak_rss) = process_usage();
    let wall = wall0.elapsed().as_secs_f64();
    let provider = one.cameras[0].providers.as_ref().map(|p| p.active.clone()).unwrap_or_default();
    let times_all: Vec<&StageTimes> = all.iter().flat_map(|r| r.cameras.iter().map(|c| &c.times)).collect();
    Ok(json!({
        "model": cfg.model_path().file_name().map(|f| f.to_string_lossy().to_string()),
        "execution_provider": provider,
        "frames": opts.frames,
        "streams": names.len(),
        "input_roi": [roi_shape[3], roi_shape[2]],
        "input_full": [full_shape[3], full_shape[2]],
        "pipeline_fps": round3(fps_one),
        "pipeline_fps_per_stream_all": per_stream_all.iter().map(|v| round3(*v)).collect::<Vec<_>>(),
        "pipeline_fps_total_all": round3(per_stream_all.iter().sum()),
        "inference_only_fps": round3(inference_only_fps),
        "inference_ms_roi": round3(roi_ms),
        "inference_ms_full_640": round3(full_ms),
        "efficiency": round3(fps_one / inference_only_fps),
        "roi_saving": round3(roi_saving),
        "stage_ms": stage_json(&[&one.cameras[0].times]),
        "diagnosis": diagnosis_cost(&one.cameras[0].times),
        "stage_ms_all_streams": stage_json(&times_all),
        "cpm_object_age_ms": age,
        "cpm_encode_ms": encode,
        "recording": recording,
        "frames_dropped_all": all.iter().flat_map(|r| r.cameras.iter().map(|c| c.frames_dropped)).sum::<u64>(),
        "cpu_s": round3(cpu1 - cpu0),
        "wall_s": round3(wall),
        "cpu_utilisation": round3((cpu1 - cpu0) / wall),
        "peak_rss_mib": round3(peak_rss as f64 / (1024.0 * 1024.0)),
    }))
}

/// What recording costs at the config's `[record]` rate: the same real-time playback without
/// and with `--record` (one after the other, this process's CPU seconds around each), the
/// difference as a share of one core, and the file's growth.
fn recording_cost(cfg: &Config, names: &[String], frames: u64) -> anyhow::Result<serde_json::Value> {
    let file = std::env::temp_dir().join(format!("polecam-bench-{}.mcap", std::process::id()));
    let (c0, _) = process_usage();
    let plain = run_streams(cfg, names.to_vec(), frames, true, None).context("real-time run without recording")?;
    let (c1, _) = process_usage();
    let recorded = run_streams_recording(cfg, names.to_vec(), frames, true, None, Some(&file))
        .context("real-time run with recording")?;
    let (c2, _) = process_usage();
    let own = recorded.recording.as_ref().map_or(0.0, |s| {
        (s.writer_cpu_ns.load(std::sync::atomic::Ordering::Relaxed)
            + s.producer_ns.load(std::sync::atomic::Ordering::Relaxed)) as f64
            / 1e9
    });
    let bytes = std::fs::metadata(&file).map(|m| m.len()).unwrap_or(0);
    let _ = std::fs::remove_file(&file);
    let (cpu_plain, cpu_rec) = (c1 - c0, c2 - c1);
    Ok(json!({
        "image_hz": cfg.record.image_hz,
        "cpu_s_without": round3(cpu_plain), "cpu_s_with": round3(cpu_rec),
        "wall_s": round3(recorded.wall_s),
        // Measured where it is spent: the writer thread's CPU and the workers' recording work.
        "cpu_core_share": round3(own / recorded.wall_s.max(1e-9)),
        "cpu_s_recording": round3(own),
        // The whole process with and without (noisy on a shared 2-core machine: inference dominates).
        "cpu_core_share_difference": round3((cpu_rec - cpu_plain) / recorded.wall_s.max(1e-9)),
        "mb_per_min": round3(bytes as f64 / 1e6 / (recorded.wall_s / 60.0).max(1e-9)),
        "mb": round3(bytes as f64 / 1e6),
        "frames_processed": [plain.cameras.iter().map(|c| c.frames_processed).sum::<u64>(), recorded.cameras.iter().map(|c| c.frames_processed).sum::<u64>()],
    }))
}

fn round3(v: f64) -> f64 {
    (v * 1000.0).round() / 1000.0
}

#[derive(clap::Args)]
pub struct Args {
    #[arg(long)]
    config: std::path::PathBuf,
    /// Frames per stream in the throughput runs.
    #[arg(long, default_value_t = 300)]
    frames: u64,
    /// Frames whose prepared inputs the inference-only run replays.
    #[arg(long, default_value_t = 60)]
    inference_frames: usize,
    /// Seconds of real-time playback for the CPM object age (0 = skip).
    #[arg(long, default_value_t = 10.0)]
    realtime_seconds: f64,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run_command(a: Args) -> anyhow::Result<()> {
    let cfg = Config::load(&a.config)?;
    let r = run(
        &cfg,
        &BenchOptions { frames: a.frames, inference_frames: a.inference_frames, realtime_seconds: a.realtime_seconds },
    )?;
    if a.json {
        println!("{r}");
    } else {
        println!("{}", serde_json::to_string_pretty(&r)?);
    }
    Ok(())
}
