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
//! with its own ONNX Runtime session, [`CameraPath`]); the CPM scheduler runs on a tokio
//! runtime. Between capture and inference a drop-oldest queue keeps latency bounded.

mod camera_path;
pub mod replay;
mod worker;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context};

pub use camera_path::{CameraPath, InputSizing, PathError, PathTimes};

use crate::capture::{self, CaptureOptions, CaptureStats, FramePool};
use crate::config::{Camera, Config};
use crate::detect::ProviderChoice;
use crate::emit::{self, EmitStats, ObjectTable, ObuEndpoint};
use crate::merge::MergeGate;
use crate::output::{ObjectsSender, ObjectsWriter};
use crate::queue::DropOldestQueue;
use crate::record::{Recorder, RecordingFile, Session};
use crate::samples::StageTimes;
use crate::telemetry::health::{self, CameraHandle, Health};
use crate::telemetry::live::{self, Live, LiveCamera};
use crate::track::IdAllocator;
use crate::types::CameraId;
use v2x::sync::Locked;
use worker::WorkerContext;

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
    /// Receives the live camera handles and the object table once the pipeline runs.
    pub observe: Option<crossbeam_channel::Sender<(Vec<CameraHandle>, Arc<ObjectTable>)>>,
    /// SIGTERM and SIGINT stop the run in order (`polecam run`; see [`stop_on_signals`]).
    pub stop_on_signals: bool,
}

/// A finished run.
pub struct RunReport {
    pub cameras: Vec<CameraReport>,
    pub emit: EmitStats,
    /// The broker link's counters, when `[mqtt]` named a broker.
    pub mqtt: Option<Arc<v2x::broker::BrokerStats>>,
    /// The recording's counters, when recording.
    pub recording: Option<Arc<v2x::recording::RecordStats>>,
    /// Why the run ended: "the sources ended", or the signal that stopped it.
    pub stopped_by: String,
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
    /// Frames that were waiting in the queue when the run was stopped, dropped unprocessed.
    pub frames_dropped_at_stop: u64,
}

/// The threads of one camera: capture, and inference through to the object table.
struct CameraThreads {
    capture: JoinHandle<()>,
    worker: JoinHandle<anyhow::Result<()>>,
}

/// What every camera path shares.
struct Shared {
    cfg: Arc<Config>,
    table: Arc<ObjectTable>,
    ids: Arc<Mutex<IdAllocator>>,
    stop: Arc<AtomicBool>,
    objects_out: Option<ObjectsSender>,
    merge_gate: Option<Arc<MergeGate>>,
    progress: Option<indicatif::MultiProgress>,
    /// The live view's streams (with a telemetry server only).
    live: Vec<Arc<LiveCamera>>,
    /// The workers' turns from tracking to landing (see [`WorkerContext::order`]).
    order: Arc<Mutex<()>>,
    recorder: Option<Recorder>,
}

/// Runs the pipeline until the sources end (or `frames` per camera), emitting CPMs meanwhile.
pub fn run(cfg: Config, opts: RunOptions) -> anyhow::Result<RunReport> {
    // Every log line of this unit, its camera threads' too, carries the unit's span.
    let _unit = tracing::info_span!("polecam", station_id = cfg.pole.station_id).entered();
    let started = Instant::now();
    let cfg = Arc::new(cfg);
    let (writer, objects_out) = match opts.objects_out.as_deref().map(ObjectsWriter::spawn).transpose()? {
        Some((w, tx)) => (Some(w), Some(tx)),
        None => (None, None),
    };
    if let Some(dir) = &opts.annotate {
        std::fs::create_dir_all(dir).with_context(|| format!("--annotate {}", dir.display()))?;
    }
    let cams: Vec<&Camera> =
        cfg.cameras.iter().filter(|c| opts.cameras.is_empty() || opts.cameras.contains(&c.name)).collect();
    if cams.is_empty() {
        return Err(anyhow!(
            "no camera selected (config has {:?})",
            cfg.cameras.iter().map(|c| &c.name).collect::<Vec<_>>()
        ));
    }
    if cfg.privacy == crate::privacy::Privacy::Off {
        tracing::warn!("privacy = \"off\" in {}: live view, annotated frames and recordings show people and number plates unmasked", cfg.source_path.display());
    }
    // The runtime (CPM emission, the broker, the signals) comes first: a SIGTERM while the
    // models load is an orderly stop too.
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(1).thread_name("cpm").enable_all().build()?;
    let stop = Arc::new(AtomicBool::new(false));
    let stopped_by = Arc::new(Mutex::new(None));
    if opts.stop_on_signals {
        stop_on_signals(&rt, stop.clone(), stopped_by.clone())?;
    }
    let recording = match &cfg.record.path {
        Some(p) => Some(start_recording(&cfg, Path::new(p), opts.framing.unwrap_or(cfg.obu.framing))?),
        None => None,
    };
    let recorder = recording.as_ref().map(|r| r.recorder().clone());
    let shared = Shared {
        cfg: cfg.clone(),
        table: Arc::new(ObjectTable::new()),
        ids: IdAllocator::shared(),
        stop: stop.clone(),
        objects_out,
        merge_gate: cfg.merge.as_ref().map(|m| Arc::new(MergeGate::new(m))),
        progress: opts.progress.then(indicatif::MultiProgress::new),
        live: if cfg.telemetry.listen.is_some() {
            cams.iter().map(|c| Arc::new(LiveCamera::new(&c.name))).collect()
        } else {
            Vec::new()
        },
        order: Arc::new(Mutex::new(())),
        recorder: recorder.clone(),
    };
    let mut handles = Vec::new();
    let mut threads = Vec::new();
    for cam in cams {
        let (h, t) = start_camera(&shared, cam, &opts)?;
        handles.push(h);
        threads.push(t);
    }
    // The workers hold the writer's senders now: it ends when they do.
    let Shared { table, stop, merge_gate, objects_out, live, .. } = shared;
    drop(objects_out);

    // CPM emission on tokio, until every camera path has finished. One worker thread: the
    // scheduler must run while this thread waits for the cameras.
    let emit_cfg = cfg.emit_config();
    let emit_sensors = emit_cfg.cameras.clone();
    let emit_stats = Arc::new(Mutex::new(EmitStats::default()));
    let signer = cfg.security.signer(|p| cfg.resolve(p)).map_err(|e| anyhow!("security: {e}"))?;
    let endpoint = ObuEndpoint {
        url: opts.obu_url.clone().or_else(|| cfg.obu.url.clone()),
        framing: opts.framing.unwrap_or(cfg.obu.framing),
        pcap: opts.pcap.clone().or_else(|| cfg.obu.pcap.clone()),
        signer,
    };
    let sender = rt.block_on(emit::connect_obu(endpoint, &emit_cfg))?;
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    if let (Some(gate), Some(m)) = (&merge_gate, &cfg.merge) {
        let target = v2x::link::parse_udp_url(&m.url).map_err(|e| anyhow!("merge.url: {e}"))?;
        tracing::info!("merge output: gate on camera '{}' → {target} at {} Hz", m.camera, m.rate_hz);
        rt.spawn(crate::merge::run_sender(gate.clone(), target, m.rate_hz, stop_rx.clone()));
    }
    if let Some(tx) = &opts.observe {
        let _ = tx.send((handles.clone(), table.clone()));
    }
    let link_stats = sender.as_ref().map(|s| s.stats().clone());
    let broker = connect_broker(&cfg, &rt)?;
    let mqtt_out = broker.as_ref().map(|b| emit::MqttOut::new(b.link.handle(), &cfg.mqtt, &emit_cfg));
    let observer = recorder.clone().map(|r| {
        let mut json = Vec::with_capacity(4096);
        Box::new(move |now: Instant, at: std::time::SystemTime, built: &emit::BuiltCycle| {
            json.clear();
            if !built.segments.is_empty() && serde_json::to_writer(&mut json, &built.cpm).is_err() {
                json.clear();
            }
            r.cycle(now, at, built, &json);
        }) as emit::CycleObserver
    });
    let scheduler = rt.spawn(emit::run_scheduler(
        emit_cfg,
        table.clone(),
        sender,
        mqtt_out,
        emit_stats.clone(),
        stop_rx.clone(),
        observer,
    ));
    let stale = Duration::from_millis(cfg.telemetry.stale_after_ms);
    let mut health = Health::new(handles.clone(), emit_stats.clone(), link_stats, table.clone(), stale)
        .with_clock_sync(cfg.telemetry.clock_sync);
    if let Some(b) = &broker {
        health = health.with_mqtt(b.link.stats().clone());
    }
    let health = Arc::new(health);
    if let Some(r) = &recorder {
        rt.spawn(record_health(health.clone(), r.clone(), cfg.pole.station_id, stop_rx.clone()));
    }
    if let Some(b) = &broker {
        rt.spawn(publish_health(
            health.clone(),
            b.link.handle(),
            b.health_topic.clone(),
            cfg.pole.station_id,
            Duration::from_secs_f64(cfg.mqtt.health_every_s),
            stop_rx,
        ));
    }
    if let Some(addr) = &cfg.telemetry.listen {
        let sensors = cfg.cameras.iter().zip(&emit_sensors).map(|(c, g)| (c.name.clone(), g.clone())).collect();
        live::serve(addr, health, Some(Arc::new(Live { cameras: live, sensors })), cfg.telemetry.token.clone())?;
    }
    let _ = sd_notify::notify(&[sd_notify::NotifyState::Ready]);
    health::spawn_watchdog(&handles, stop.clone())?;

    let worker_error = join_cameras(threads, &stop);
    let stopped_by = stopped_by.locked().map_or_else(|| "the sources ended".to_string(), |s: &str| s.to_string());
    // The scheduler's last cycle and the last health go out on this (see `every`).
    let _ = stop_tx.send(true);
    let _ = rt.block_on(scheduler);
    let mqtt = broker.as_ref().map(|b| b.link.stats().clone());
    if let Some(b) = broker {
        let last = offline_status(&b.health_topic, cfg.pole.station_id, "stopped");
        rt.block_on(b.link.close(Some(last), Duration::from_secs(2)));
    }
    if let Some(w) = writer {
        w.finish()?;
    }
    let recording_stats = recording.as_ref().map(|r| r.recorder().stats().clone());
    drop(recorder);
    if let Some(r) = recording {
        let stats = r.recorder().stats().clone();
        let path = r.finish()?;
        tracing::info!(
            "recorded {} ({} messages, {} images, {:.1} MB)",
            path.display(),
            stats.jobs.load(Ordering::Relaxed),
            stats.images.load(Ordering::Relaxed),
            stats.bytes.load(Ordering::Relaxed) as f64 / 1e6
        );
    }
    if let Some(e) = worker_error {
        return Err(e);
    }
    let emit = emit_stats.locked().clone();
    let report = RunReport {
        cameras: handles.iter().map(report_of).collect(),
        emit,
        mqtt,
        recording: recording_stats,
        stopped_by,
        wall_s: started.elapsed().as_secs_f64(),
    };
    let at_stop: u64 = report.cameras.iter().map(|c| c.frames_dropped_at_stop).sum();
    tracing::info!(
        "stopped: {} after {:.1} s ({} CPM cycles; {at_stop} queued frames dropped at the stop)",
        report.stopped_by,
        report.wall_s,
        report.emit.cycles
    );
    Ok(report)
}

/// SIGTERM (systemd's stop, a reboot) and SIGINT (Ctrl-C) stop the run in order: the capture
/// stops, the frames still queued are dropped (counted), the scheduler's last CPM cycle and the
/// last health go out, the broker gets the retained "stopped" status, the recording is finished
/// with its summary, and `polecam run` exits 0 after logging why. A second signal ends the
/// process at once (exit 128 + signal number, the shell's convention), for a stop that hangs.
fn stop_on_signals(
    rt: &tokio::runtime::Runtime,
    stop: Arc<AtomicBool>,
    stopped_by: Arc<Mutex<Option<&'static str>>>,
) -> anyhow::Result<()> {
    use tokio::signal::unix::{signal, SignalKind};
    // Registered here, before the cameras start, not inside the task: from now on a signal
    // no longer has its default action (ending the process).
    let _in_rt = rt.enter();
    let mut term = signal(SignalKind::terminate()).context("SIGTERM handler")?;
    let mut int = signal(SignalKind::interrupt()).context("SIGINT handler")?;
    rt.spawn(async move {
        let first = tokio::select! {
            _ = term.recv() => "SIGTERM",
            _ = int.recv() => "SIGINT",
        };
        tracing::warn!("{first}: stopping in order (a second signal stops at once)");
        // systemd shows "deactivating" from here, not a hung service.
        let _ = sd_notify::notify(&[sd_notify::NotifyState::Stopping]);
        *stopped_by.locked() = Some(first);
        stop.store(true, Ordering::Relaxed);
        let (second, code) = tokio::select! {
            _ = term.recv() => ("SIGTERM", 128 + 15),
            _ = int.recv() => ("SIGINT", 128 + 2),
        };
        tracing::error!("{second} again: stopping at once, without finishing the recording");
        std::process::exit(code);
    });
    Ok(())
}

/// Opens the recording: the session message holds the config as read and each calibration's
/// hash, so that `polecam replay` rebuilds this pipeline (and refuses a changed calibration).
fn start_recording(cfg: &Config, path: &Path, framing: v2x::framing::Framing) -> anyhow::Result<RecordingFile> {
    use sha2::Digest;
    let config_text =
        std::fs::read_to_string(&cfg.source_path).with_context(|| format!("{}", cfg.source_path.display()))?;
    let mut calibration_sha256 = std::collections::BTreeMap::new();
    for c in &cfg.cameras {
        let bytes = std::fs::read(&c.calibration.path)
            .with_context(|| format!("camera '{}': {}", c.name, c.calibration.path.display()))?;
        let hex: String = sha2::Sha256::digest(&bytes).iter().map(|b| format!("{b:02x}")).collect();
        calibration_sha256.insert(c.name.clone(), hex);
    }
    let config_path = std::fs::canonicalize(&cfg.source_path).unwrap_or_else(|_| cfg.source_path.clone());
    let session = Session {
        polecam_version: env!("CARGO_PKG_VERSION").into(),
        config_path,
        config_text,
        framing,
        calibration_sha256,
        epoch_utc_ns: 0,
    };
    let file = Recorder::create(path, cfg.record.clone(), session)?;
    tracing::info!(
        "recording to {} (frames at {} Hz per camera, masked: {:?})",
        path.display(),
        cfg.record.image_hz,
        cfg.privacy
    );
    Ok(file)
}

/// The health status into the recording once a second.
async fn record_health(
    health: Arc<Health>,
    recorder: Recorder,
    station_id: u32,
    stop: tokio::sync::watch::Receiver<bool>,
) {
    every(Duration::from_secs(1), Duration::ZERO, stop, || recorder.health(health.status_json(station_id).to_string()))
        .await;
}

/// Runs `f` every `period`, the first time after `first_after`, and once more when `stop`
/// turns true.
async fn every(
    period: Duration,
    first_after: Duration,
    mut stop: tokio::sync::watch::Receiver<bool>,
    mut f: impl FnMut(),
) {
    let mut ticker = tokio::time::interval_at(tokio::time::Instant::now() + first_after, period);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tokio::select! {
            _ = ticker.tick() => {}
            _ = stop.changed() => {}
        }
        f();
        if *stop.borrow() {
            // The last one goes out at the stop: what the pole knew when it stopped.
            break;
        }
    }
}

/// The pole's broker link and its retained health topic.
struct Broker {
    link: v2x::broker::BrokerLink,
    health_topic: String,
}

/// The retained status a broker keeps when the pole is gone: its last will, or the last
/// message of an orderly stop.
fn offline_status(topic: &str, station_id: u32, reason: &str) -> v2x::broker::Outgoing {
    let payload = serde_json::json!({ "station_id": station_id, "status": "offline", "reasons": [reason] })
        .to_string()
        .into_bytes();
    v2x::broker::Outgoing { topic: topic.to_string(), payload, qos: v2x::broker::Qos::AtLeastOnce, retain: true }
}

/// Opens the broker link of `[mqtt]` (none without a URL). Connecting happens in the
/// background: a broker that is away does not stop the pole, its messages wait (bounded).
fn connect_broker(cfg: &Config, rt: &tokio::runtime::Runtime) -> anyhow::Result<Option<Broker>> {
    if cfg.mqtt.url.is_none() {
        return Ok(None);
    }
    let station = cfg.pole.station_id;
    let health_topic = cfg.mqtt.topics().health(cfg.pole.lat_deg, cfg.pole.lon_deg, station);
    let will = offline_status(&health_topic, station, "connection lost");
    let options = cfg
        .mqtt
        .options(&format!("polecam-{station}"), Some(will), |p| cfg.resolve(p))
        .map_err(|e| anyhow!("{}: {e}", cfg.source_path.display()))?;
    let birth = v2x::broker::Outgoing {
        topic: health_topic.clone(),
        payload: serde_json::json!({ "station_id": station, "status": "starting" }).to_string().into_bytes(),
        qos: v2x::broker::Qos::AtLeastOnce,
        retain: true,
    };
    let _guard = rt.enter();
    let link =
        v2x::mqtt::spawn(options, cfg.mqtt.buffer_messages, Some(birth), Vec::new(), Arc::new(Default::default()));
    tracing::info!(
        "MQTT: publishing CPMs to {} on {}",
        link.broker(),
        cfg.mqtt.topics().message(v2x::framing::MessageKind::Cpm, cfg.pole.lat_deg, cfg.pole.lon_deg, station)
    );
    Ok(Some(Broker { link, health_topic }))
}

/// Refreshes the retained health status every `every`.
async fn publish_health(
    health: Arc<Health>,
    mqtt: v2x::broker::BrokerHandle,
    topic: String,
    station_id: u32,
    period: Duration,
    stop: tokio::sync::watch::Receiver<bool>,
) {
    // The first status after one period: the birth message says "starting" until then.
    every(period, period, stop, || {
        let doc = health.status_json(station_id).to_string();
        mqtt.publish(&topic, doc.as_bytes(), v2x::broker::Qos::AtLeastOnce, true);
    })
    .await;
}

/// Opens a camera's source and starts its capture and inference threads.
fn start_camera(shared: &Shared, cam: &Camera, opts: &RunOptions) -> anyhow::Result<(CameraHandle, CameraThreads)> {
    let cfg = &shared.cfg;
    let source =
        capture::open_source(&cam.source, |p| cfg.resolve(p)).map_err(|e| anyhow!("camera '{}': {e}", cam.name))?;
    let total = source.frame_count();
    let (realtime, looping) = cam.source.pacing();
    let realtime = opts.realtime.unwrap_or(realtime);
    let queue = DropOldestQueue::new(cam.queue_capacity);
    let pool = FramePool::new(cam.queue_capacity + 3);
    let handle = CameraHandle::new(
        CameraId { name: Arc::from(cam.name.as_str()), sensor_id: cam.sensor_id },
        queue.clone(),
        Arc::new(CaptureStats::default()),
    );
    // Lossless hand-over only for a recording played as fast as possible: dropping there
    // would only throw work away.
    let capture_opts = CaptureOptions {
        realtime,
        looping: opts.looping.unwrap_or(looping),
        max_frames: opts.frames,
        lossless: !cam.source.is_live() && !realtime,
        max_backoff: Duration::from_secs(1),
    };
    let capture = capture::spawn_capture(
        cam.name.clone(),
        source,
        capture_opts,
        queue,
        pool.clone(),
        shared.stop.clone(),
        handle.capture.clone(),
    )?;
    let bar = shared.progress.as_ref().map(|mp| {
        let total = opts.frames.map_or(total, |f| Some(total.map_or(f, |t| t.min(f))));
        let b = mp.add(total.map_or_else(indicatif::ProgressBar::no_length, indicatif::ProgressBar::new));
        b.set_style(
            indicatif::ProgressStyle::with_template("{prefix:>8} {bar:40} {pos}/{len} frames {per_sec}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b.set_prefix(cam.name.clone());
        b
    });
    let ctx = WorkerContext {
        camera: cam.clone(),
        cfg: cfg.clone(),
        handle: handle.clone(),
        pool,
        table: shared.table.clone(),
        ids: shared.ids.clone(),
        objects_out: shared.objects_out.clone(),
        annotate: opts.annotate.clone(),
        stop: shared.stop.clone(),
        merge_gate: shared.merge_gate.clone().filter(|g| g.camera == cam.name),
        live: shared.live.iter().find(|l| l.name == cam.name).cloned(),
        order: shared.order.clone(),
        recorder: shared.recorder.clone(),
    };
    let span = tracing::info_span!("camera", name = %cam.name);
    let worker = std::thread::Builder::new().name(format!("infer-{}", cam.name)).spawn(move || {
        let _span = span.entered();
        let r = worker::run(ctx, bar.as_ref());
        if let Some(b) = bar {
            b.finish();
        }
        r
    })?;
    Ok((handle, CameraThreads { capture, worker }))
}

/// Waits for every camera; the first failure stops the others and is returned.
fn join_cameras(threads: Vec<CameraThreads>, stop: &AtomicBool) -> Option<anyhow::Error> {
    let mut first_error = None;
    for t in threads {
        let result = t.worker.join().unwrap_or_else(|_| Err(anyhow!("a camera worker panicked")));
        if let Err(e) = result {
            stop.store(true, Ordering::Relaxed);
            first_error.get_or_insert(e);
        }
        let _ = t.capture.join();
    }
    first_error
}

fn report_of(h: &CameraHandle) -> CameraReport {
    let times = h.times.locked().clone();
    CameraReport {
        name: h.name().to_string(),
        frames_read: h.capture.frames_read.load(Ordering::Relaxed),
        frames_processed: times.frames,
        frames_dropped: h.queue.dropped(),
        times,
        providers: h.providers.locked().clone(),
        input_size: *h.input_size.locked(),
        tracks_alive_at_end: h.tracks_alive.load(Ordering::Relaxed),
        frames_dropped_at_stop: h.frames_dropped_at_stop.load(Ordering::Relaxed),
    }
}
