//! The wiring, and the only module that knows every stage:
//!
//! ```text
//! camera L ─ capture ─▶ queue ─▶ ROI ─ detect ─ track ─ project ─┐
//! camera R ─ capture ─▶ queue ─▶ ROI ─ detect ─ track ─ project ─┤
//!                                                                 ├─ object table ─ CPM @5 Hz ─ OBU (UDP)
//!                                                                 └─ JSON lines / annotated frames
//! ```
//!
//! Capture and inference are blocking and run on their own threads (one pair per camera, each
//! with its own ONNX Runtime session); the CPM scheduler runs on a tokio runtime. Between
//! capture and inference a drop-oldest queue keeps latency bounded.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context};
use crossbeam_channel::{Receiver, Sender};
use opencv::prelude::*;

use crate::calibration::Calibration;
use crate::capture::{self, CaptureOptions, CaptureStats, FramePool};
use crate::config::{CameraConfig, Config};
use crate::detect::{Decoder, Detector, ProviderChoice};
use crate::emit::{self, CameraGeometry, EmitConfig, EmitStats};
use crate::geometry::{motion_flags, SpeedEstimator};
use crate::object_table::ObjectTable;
use crate::output::{annotate_and_write, JsonLines};
use crate::queue::{DropOldestQueue, PopError};
use crate::roi::{input_size_for_roi, Preprocessor};
use crate::telemetry::{Stage, StageTimes};
use crate::track::{IdAllocator, Tracker};
use crate::types::{class_name, CameraId, Frame, RoadObject};

/// What `polecam run` was asked on the command line, on top of the config.
#[derive(Clone, Default)]
pub struct RunOptions {
    /// Stop each camera after this many frames.
    pub frames: Option<u64>,
    pub objects_out: Option<String>,
    pub annotate: Option<PathBuf>,
    /// Overrides of `[obu]`.
    pub obu_url: Option<String>,
    pub framing: Option<v2x::framing::Framing>,
    pub pcap: Option<String>,
    /// Override the file sources' `realtime` (false = as fast as possible).
    pub realtime: Option<bool>,
    /// Only these cameras (by name); empty = all.
    pub cameras: Vec<String>,
    pub progress: bool,
    /// Force looping of recordings (the soak test).
    pub looping: Option<bool>,
    /// Receives live views of the camera paths and the object table once they run.
    pub observe: Option<crossbeam_channel::Sender<(Vec<crate::health::CameraView>, Arc<ObjectTable>)>>,
}

/// Live state of one camera path, shared with health and the benchmark.
pub struct CameraHandle {
    pub id: CameraId,
    pub queue: Arc<DropOldestQueue<Frame>>,
    pub capture: Arc<CaptureStats>,
    pub times: Arc<Mutex<StageTimes>>,
    pub providers: Arc<Mutex<Option<ProviderChoice>>>,
    pub input_size: Arc<Mutex<Option<(u32, u32)>>>,
    pub tracks_alive: Arc<std::sync::atomic::AtomicUsize>,
}

/// A finished run.
pub struct RunReport {
    pub cameras: Vec<CameraReport>,
    pub emit: EmitStats,
    pub wall_s: f64,
}

pub struct CameraReport {
    pub name: String,
    pub frames_read: u64,
    pub frames_processed: u64,
    pub frames_dropped: u64,
    pub times: StageTimes,
    pub providers: Option<ProviderChoice>,
    pub input_size: Option<(u32, u32)>,
    pub tracks_alive_at_end: usize,
}

struct WorkerContext {
    camera: CameraConfig,
    id: CameraId,
    cfg: Arc<Config>,
    calibration: Arc<Calibration>,
    queue: Arc<DropOldestQueue<Frame>>,
    pool: FramePool,
    table: Arc<ObjectTable>,
    ids: Arc<Mutex<IdAllocator>>,
    objects_tx: Option<(Sender<Vec<RoadObject>>, Receiver<Vec<RoadObject>>)>,
    annotate: Option<PathBuf>,
    times: Arc<Mutex<StageTimes>>,
    providers: Arc<Mutex<Option<ProviderChoice>>>,
    input_size: Arc<Mutex<Option<(u32, u32)>>>,
    tracks_alive: Arc<std::sync::atomic::AtomicUsize>,
    stop: Arc<AtomicBool>,
    merge_gate: Option<Arc<crate::merge::MergeGate>>,
}

/// Loads each camera's calibration (already validated by the config loader).
fn calibration_of(cfg: &Config, cam: &CameraConfig) -> anyhow::Result<Calibration> {
    Calibration::load(&cfg.resolve(&cam.calibration)).map_err(|e| anyhow!("camera '{}': {e}", cam.name))
}

/// The CPM's view of the cameras: sectors from ROI, field of view and calibrated range.
pub fn emit_config(cfg: &Config) -> anyhow::Result<EmitConfig> {
    let mut cameras = Vec::new();
    for c in &cfg.cameras {
        let cal = calibration_of(cfg, c)?;
        cameras.push(CameraGeometry::new(c.sensor_id, c.heading_deg, c.hfov_deg, c.roi.x, c.roi.width, cal.image_width, cal.max_distance_m()));
    }
    Ok(EmitConfig {
        station_id: cfg.pole.station_id,
        pole: v2x::GeoPosition {
            lat_deg: cfg.pole.lat_deg,
            lon_deg: cfg.pole.lon_deg,
            altitude_m: cfg.pole.altitude_m,
            semi_major_m: cfg.pole.position_confidence_m,
            semi_minor_m: cfg.pole.position_confidence_m,
            semi_major_orientation_deg: 0.0,
        },
        cameras,
        period: Duration::from_secs_f64(1.0 / cfg.cpm.rate_hz),
        max_object_age: Duration::from_millis(cfg.cpm.max_object_age_ms),
        max_message_bytes: cfg.cpm.max_message_bytes,
        encoding: cfg.cpm.encoding,
        include_stationary: cfg.cpm.include_stationary,
    })
}

/// Runs the pipeline until the sources end (or `frames` per camera), emitting CPMs meanwhile.
pub fn run(cfg: Config, opts: RunOptions) -> anyhow::Result<RunReport> {
    let started = Instant::now();
    let cfg = Arc::new(cfg);
    if cfg.cpm.encoding == v2x::cpm::CpmEncoding::Asn1cCompat {
        tracing::warn!("cpm.encoding = \"asn1c-compat\": CPMs are written WITHOUT the container-count extension bit; they are not conformant to TS 103 324 and only asn1c-based receivers (Vanetza, ROS etsi_its_messages) read them");
    }
    let ids = IdAllocator::shared();
    let table = Arc::new(ObjectTable::new());
    let stop = Arc::new(AtomicBool::new(false));

    // JSON lines writer: workers hand over filled Vecs and get them back for reuse.
    let (writer, objects_channels) = match &opts.objects_out {
        Some(target) => {
            let mut out = JsonLines::create(target)?;
            let (tx, rx) = crossbeam_channel::bounded::<Vec<RoadObject>>(256);
            let (back_tx, back_rx) = crossbeam_channel::bounded::<Vec<RoadObject>>(256);
            let h = std::thread::Builder::new().name("objects-out".into()).spawn(move || -> std::io::Result<()> {
                for batch in rx {
                    for o in &batch {
                        out.write(o)?;
                    }
                    let mut batch = batch;
                    batch.clear();
                    let _ = back_tx.try_send(batch);
                }
                out.flush()
            })?;
            (Some(h), Some((tx, back_rx)))
        }
        None => (None, None),
    };
    if let Some(dir) = &opts.annotate {
        std::fs::create_dir_all(dir).with_context(|| format!("--annotate {}", dir.display()))?;
    }

    let mut handles: Vec<CameraHandle> = Vec::new();
    let mut threads: Vec<(JoinHandle<()>, JoinHandle<anyhow::Result<()>>)> = Vec::new();
    let cams: Vec<&CameraConfig> = cfg.cameras.iter().filter(|c| opts.cameras.is_empty() || opts.cameras.contains(&c.name)).collect();
    if cams.is_empty() {
        return Err(anyhow!("no camera selected (config has {:?})", cfg.cameras.iter().map(|c| &c.name).collect::<Vec<_>>()));
    }
    let progress = opts.progress.then(indicatif::MultiProgress::new);
    let merge_gate = cfg.merge.as_ref().map(|m| Arc::new(crate::merge::MergeGate::new(m)));
    for cam in cams {
        let calibration = Arc::new(calibration_of(&cfg, cam)?);
        let source = capture::open_source(&cam.source, |p| cfg.resolve(p)).map_err(|e| anyhow!("camera '{}': {e}", cam.name))?;
        let total = source.frame_count();
        let (realtime, looping) = capture::pacing(&cam.source);
        let realtime = opts.realtime.unwrap_or(realtime);
        let looping = opts.looping.unwrap_or(looping);
        let recording = !matches!(cam.source, crate::config::SourceConfig::V4l2 { .. } | crate::config::SourceConfig::Gstreamer { .. });
        let queue = DropOldestQueue::new(cam.queue_capacity);
        let pool = FramePool::new(cam.queue_capacity + 3);
        let cap_stats = Arc::new(CaptureStats::default());
        let id = CameraId { name: Arc::from(cam.name.as_str()), sensor_id: cam.sensor_id };
        let capture_thread = capture::spawn_capture(
            cam.name.clone(),
            source,
            CaptureOptions { realtime, looping, max_frames: opts.frames, lossless: recording && !realtime, max_backoff: Duration::from_secs(1) },
            queue.clone(),
            pool.clone(),
            stop.clone(),
            cap_stats.clone(),
        )?;
        let handle = CameraHandle {
            id: id.clone(),
            queue: queue.clone(),
            capture: cap_stats,
            times: Arc::new(Mutex::new(StageTimes::default())),
            providers: Arc::new(Mutex::new(None)),
            input_size: Arc::new(Mutex::new(None)),
            tracks_alive: Arc::new(Default::default()),
        };
        let bar = progress.as_ref().map(|mp| {
            let total = opts.frames.map_or(total, |f| Some(total.map_or(f, |t| t.min(f))));
            let b = mp.add(total.map_or_else(indicatif::ProgressBar::no_length, indicatif::ProgressBar::new));
            b.set_style(indicatif::ProgressStyle::with_template("{prefix:>8} {bar:40} {pos}/{len} frames {per_sec}").unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()));
            b.set_prefix(cam.name.clone());
            b
        });
        let ctx = WorkerContext {
            camera: cam.clone(),
            id,
            cfg: cfg.clone(),
            calibration,
            queue,
            pool,
            table: table.clone(),
            ids: ids.clone(),
            objects_tx: objects_channels.clone(),
            annotate: opts.annotate.clone(),
            times: handle.times.clone(),
            providers: handle.providers.clone(),
            input_size: handle.input_size.clone(),
            tracks_alive: handle.tracks_alive.clone(),
            stop: stop.clone(),
            merge_gate: merge_gate.clone().filter(|g| g.camera == cam.name),
        };
        let worker = std::thread::Builder::new().name(format!("infer-{}", cam.name)).spawn(move || {
            let r = camera_worker(ctx, bar.as_ref());
            if let Some(b) = bar {
                b.finish();
            }
            r
        })?;
        threads.push((capture_thread, worker));
        handles.push(handle);
    }
    drop(objects_channels);

    // CPM emission on tokio, until every camera path has finished.
    let emit_cfg = emit_config(&cfg)?;
    let emit_stats = Arc::new(Mutex::new(EmitStats::default()));
    // One worker thread: the scheduler must run while this thread waits for the cameras.
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(1).thread_name("cpm").enable_all().build()?;
    let obu_url = opts.obu_url.clone().or_else(|| cfg.obu.url.clone());
    let framing = opts.framing.unwrap_or(cfg.obu.framing);
    let pcap = opts.pcap.clone().or_else(|| cfg.obu.pcap.clone());
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let sender = match &obu_url {
        Some(url) => {
            let target = v2x::link::parse_udp_url(url).map_err(|e| anyhow!("--obu: {e}"))?;
            let pcap_writer = match &pcap {
                Some(p) => Some(v2x::pcap::PcapWriter::create(std::path::Path::new(p))?),
                None => None,
            };
            let source = v2x::framing::GnSource { station_id: cfg.pole.station_id, station_type: v2x::cam::station_type::ROAD_SIDE_UNIT, position: emit_cfg.pole };
            let s = rt.block_on(v2x::link::ObuSender::connect(target, framing, source, Arc::new(Default::default()), pcap_writer))?;
            tracing::info!("sending CPMs at {} Hz to {target} ({framing:?} framing)", cfg.cpm.rate_hz);
            Some(s)
        }
        None => {
            tracing::info!("no OBU configured ([obu] url / --obu): CPMs are built but not sent");
            None
        }
    };
    if let (Some(gate), Some(m)) = (&merge_gate, &cfg.merge) {
        let target = v2x::link::parse_udp_url(&m.url).map_err(|e| anyhow!("merge.url: {e}"))?;
        tracing::info!("merge output: gate on camera '{}' → {target} at {} Hz", m.camera, m.rate_hz);
        rt.spawn(crate::merge::run_sender(gate.clone(), target, m.rate_hz, stop_rx.clone()));
    }
    if let Some(tx) = &opts.observe {
        let _ = tx.send((handles.iter().map(crate::health::CameraView::of).collect(), table.clone()));
    }
    let link_stats = sender.as_ref().map(|s| s.stats().clone());
    let scheduler = rt.spawn(emit::run_scheduler(emit_cfg, table.clone(), sender, emit_stats.clone(), stop_rx));
    if let Some(addr) = &cfg.telemetry.listen {
        let health = Arc::new(crate::health::Health::new(
            handles.iter().map(crate::health::CameraView::of).collect(),
            emit_stats.clone(),
            link_stats.clone(),
            table.clone(),
            Duration::from_millis(cfg.telemetry.stale_after_ms),
        ));
        crate::health::serve(addr, health)?;
    }
    // systemd: ready now; then a keep-alive only while frames keep flowing (a hung pipeline
    // stops the keep-alives and is restarted by WatchdogSec).
    let _ = sd_notify::notify(&[sd_notify::NotifyState::Ready]);
    if let Some(interval) = sd_notify::watchdog_enabled() {
        let progress: Vec<_> = handles.iter().map(|h| (h.times.clone(), h.capture.clone())).collect();
        let stop_wd = stop.clone();
        std::thread::Builder::new().name("watchdog".into()).spawn(move || {
            let mut last = 0u64;
            while !stop_wd.load(Ordering::Relaxed) {
                std::thread::sleep(interval / 3);
                let frames: u64 = progress.iter().map(|(t, _)| t.lock().unwrap_or_else(|e| e.into_inner()).frames).sum();
                let all_ended = progress.iter().all(|(_, c)| c.ended.load(Ordering::Relaxed));
                if frames > last || all_ended {
                    let _ = sd_notify::notify(&[sd_notify::NotifyState::Watchdog]);
                }
                last = frames;
            }
        })?;
    }

    let mut worker_error = None;
    for (cap, worker) in threads {
        match worker.join() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                stop.store(true, Ordering::Relaxed);
                worker_error.get_or_insert(e);
            }
            Err(_) => {
                stop.store(true, Ordering::Relaxed);
                worker_error.get_or_insert(anyhow!("a camera worker panicked"));
            }
        }
        let _ = cap.join();
    }
    let _ = stop_tx.send(true);
    let _ = rt.block_on(scheduler);
    if let Some(w) = writer {
        match w.join() {
            Ok(r) => r.context("writing objects")?,
            Err(_) => return Err(anyhow!("objects writer panicked")),
        }
    }
    if let Some(e) = worker_error {
        return Err(e);
    }
    let emit = emit_stats.lock().unwrap_or_else(|e| e.into_inner()).clone();
    let cameras = handles
        .iter()
        .map(|h| {
            let times = h.times.lock().unwrap_or_else(|e| e.into_inner()).clone();
            CameraReport {
                name: h.id.name.to_string(),
                frames_read: h.capture.frames_read.load(Ordering::Relaxed),
                frames_processed: times.frames,
                frames_dropped: h.queue.dropped(),
                times,
                providers: h.providers.lock().unwrap_or_else(|e| e.into_inner()).clone(),
                input_size: *h.input_size.lock().unwrap_or_else(|e| e.into_inner()),
                tracks_alive_at_end: h.tracks_alive.load(Ordering::Relaxed),
            }
        })
        .collect();
    Ok(RunReport { cameras, emit, wall_s: started.elapsed().as_secs_f64() })
}

fn camera_worker(ctx: WorkerContext, bar: Option<&indicatif::ProgressBar>) -> anyhow::Result<()> {
    let name = ctx.id.name.clone();
    let cfg = &ctx.cfg;
    let library = cfg.runtime.onnxruntime_library.as_ref().map(|p| cfg.resolve(p));
    let mut detector = Detector::load(&cfg.model_path(), &cfg.model, library.as_deref()).map_err(|e| anyhow!("camera '{name}': {e}"))?;
    tracing::info!("camera '{name}': {} ({})", detector.providers.summary(), detector.model_path.display());
    *ctx.providers.lock().unwrap_or_else(|e| e.into_inner()) = Some(detector.providers.clone());
    let mut decoder = Decoder::new(cfg.model.confidence, cfg.model.nms_iou, &cfg.class_filter());
    let mut tracker = Tracker::new(cfg.tracker.clone(), ctx.ids.clone());
    let min_interval_s = cfg.geometry.speed_sample_interval_ms as f64 / 1000.0;
    let mut speeds: HashMap<u16, (SpeedEstimator, u64)> = HashMap::new();
    let mut pre: Option<(u32, u32, Preprocessor)> = None;
    let mut dets = Vec::with_capacity(128);
    let mut states = Vec::with_capacity(64);
    let mut objects: Vec<RoadObject> = Vec::with_capacity(64);
    let roi = &ctx.camera.roi;

    loop {
        let frame = match ctx.queue.pop_timeout(Duration::from_millis(100)) {
            Ok(f) => f,
            Err(PopError::Timeout) => {
                if ctx.stop.load(Ordering::Relaxed) {
                    break;
                }
                continue;
            }
            Err(PopError::Closed) => break,
        };
        let t_start = Instant::now();
        let mut frame = frame;
        let (w, h) = (frame.image.cols() as u32, frame.image.rows() as u32);
        let Some(bytes) = capture::frame_bytes(&frame.image) else {
            tracing::warn!("camera '{name}': frame {} is not continuous 8-bit BGR; skipped", frame.index);
            ctx.pool.give_back(frame.image);
            continue;
        };
        if pre.as_ref().is_none_or(|(pw, ph, _)| (*pw, *ph) != (w, h)) {
            let (iw, ih) = if cfg.model.roi_shaped_input {
                input_size_for_roi(roi.width, roi.height, cfg.model.max_input_width, cfg.model.max_input_height, detector.fixed_input)
            } else {
                detector.fixed_input.unwrap_or((cfg.model.max_input_width, cfg.model.max_input_width))
            };
            let p = Preprocessor::from_config(w, h, roi, iw, ih).map_err(|e| anyhow!("camera '{name}': camera[].roi: {e}"))?;
            tracing::info!("camera '{name}': {w}x{h} frames, ROI {}x{}+{}+{} → model input {iw}x{ih}", roi.width, roi.height, roi.x, roi.y);
            *ctx.input_size.lock().unwrap_or_else(|e| e.into_inner()) = Some((iw, ih));
            pre = Some((w, h, p));
        }
        let (_, _, p) = pre.as_mut().expect("preprocessor set above");
        p.run(bytes).map_err(|e| anyhow!("camera '{name}': {e}"))?;
        let t_roi = Instant::now();
        let shape = p.input_shape();
        let letterbox = p.letterbox;
        let mut decode_ms = 0.0;
        let infer_result = detector.infer(p.input(), shape, |out, out_shape| {
            let t = Instant::now();
            let r = decoder.decode(out, out_shape, &letterbox, &mut dets);
            decode_ms = t.elapsed().as_secs_f64() * 1e3;
            r
        });
        match infer_result {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(anyhow!("camera '{name}': model {}: {e}", cfg.model_path().display())),
            Err(e) => {
                tracing::warn!("camera '{name}': frame {}: {e}", frame.index);
                ctx.pool.give_back(frame.image);
                continue;
            }
        }
        let t_infer = Instant::now();
        tracker.update(&dets, frame.captured, &mut states);
        let t_track = Instant::now();

        objects.clear();
        let t_s = frame.captured.mono.saturating_duration_since(*CLOCK_ORIGIN).as_secs_f64();
        for st in &states {
            let (u, v) = st.bbox.bottom_centre();
            let (s, distance_m, extrapolated) = ctx.calibration.distance_at_pixel(u as f64, v as f64);
            let entry = speeds.entry(st.track_id).or_insert_with(|| (SpeedEstimator::new(min_interval_s), frame.index));
            entry.1 = frame.index;
            let speed_mps = entry.0.observe(t_s, distance_m);
            let (moving, approaching) = motion_flags(speed_mps, cfg.geometry.moving_threshold_mps);
            objects.push(RoadObject {
                camera: ctx.id.clone(),
                track_id: st.track_id,
                class_id: st.class_id,
                class_name: class_name(st.class_id),
                confidence: st.confidence,
                bbox: st.bbox,
                s,
                distance_m,
                speed_mps,
                moving,
                approaching,
                extrapolated,
                frame: frame.index,
                captured: frame.captured,
                first_seen: st.first_seen,
            });
        }
        // Forget speed histories of tracks that cannot come back.
        if frame.index % 64 == 0 {
            let horizon = cfg.tracker.max_lost_frames as u64 + 2;
            speeds.retain(|_, (_, last)| frame.index.saturating_sub(*last) <= horizon);
        }
        ctx.table.update_frame(frame.captured, &objects);
        if let Some(g) = &ctx.merge_gate {
            g.observe(&objects);
        }
        let t_project = Instant::now();
        ctx.tracks_alive.store(tracker.len(), Ordering::Relaxed);

        if let Some((tx, back)) = &ctx.objects_tx {
            if !objects.is_empty() {
                let mut batch = back.try_recv().unwrap_or_default();
                batch.clone_from(&objects);
                if tx.send(batch).is_err() {
                    return Err(anyhow!("objects writer stopped"));
                }
            }
        }
        if let Some(dir) = &ctx.annotate {
            if let Err(e) = annotate_and_write(&mut frame.image, dir, &name, frame.index, roi, &ctx.calibration, &objects) {
                tracing::warn!("camera '{name}': annotate frame {}: {e}", frame.index);
            }
        }
        ctx.pool.give_back(frame.image);

        let ms = |a: Instant, b: Instant| b.saturating_duration_since(a).as_secs_f64() * 1e3;
        let mut times = ctx.times.lock().unwrap_or_else(|e| e.into_inner());
        times.frames += 1;
        times.first_start.get_or_insert(t_start);
        times.last_end = Some(t_project);
        times.record(Stage::Capture, ms(frame.captured.mono, t_start));
        times.record(Stage::Roi, ms(t_start, t_roi));
        times.record(Stage::Inference, ms(t_roi, t_infer) - decode_ms);
        times.record(Stage::Decode, decode_ms);
        times.record(Stage::Track, ms(t_infer, t_track));
        times.record(Stage::Project, ms(t_track, t_project));
        drop(times);
        if let Some(b) = bar {
            b.inc(1);
        }
    }
    Ok(())
}

/// Origin of the monotonic seconds the speed estimator works in (any fixed instant will do;
/// it is set an hour back so that no capture time precedes it).
static CLOCK_ORIGIN: std::sync::LazyLock<Instant> =
    std::sync::LazyLock::new(|| Instant::now().checked_sub(Duration::from_secs(3600)).unwrap_or_else(Instant::now));
