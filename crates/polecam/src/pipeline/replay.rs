//! `polecam replay FILE.mcap`: the tracker, the estimators and the CPM scheduler run again on
//! a recording's detections, on the recording's clocks, and rebuild its CPMs byte for byte.
//!
//! What makes it exact: the recording holds each frame's detections as the detector gave
//! them (f32, round-tripped through JSON), its three clocks (monotonic, UTC, stream), and its
//! landing number — the order in which the two camera workers took their turn from the
//! tracker update to the object table (the id allocator is shared, so this order decides the
//! ids) — and each CPM cycle's monotonic time and the last landing its snapshot held. Replay
//! lands the frames in that order, runs each cycle after its landings at its own time, and the
//! cycle ([`emit::build_cycle`]) reads no clock of its own.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};

use anyhow::{anyhow, Context};

use crate::config::Config;
use crate::emit::{self, EmitStats, ObjectTable, Scratch};
use crate::geometry::Projector;
use crate::record::{topics, CpmCycle, FrameDetections, Session};
use crate::track::{IdAllocator, Tracker};
use crate::types::{CameraId, CaptureTime, Detection, RoadObject, TrackState};

#[derive(Debug, Clone, Default)]
pub struct ReplayOptions {
    /// Write the rebuilt CPMs here (GN + BTP-B around each, as `polecam run --pcap` does).
    pub pcap: Option<PathBuf>,
    /// Use this config instead of the one the recording holds (its calibrations must match).
    pub config: Option<PathBuf>,
    /// Run the detector again on the recorded frames (where a frame has its image; the others
    /// keep their recorded detections) instead of taking the recorded detections.
    pub from_frames: bool,
}

#[derive(Debug, Clone, Default)]
pub struct ReplayReport {
    pub frames: usize,
    pub cycles: usize,
    /// Every rebuilt CPM segment, in order.
    pub cpms: Vec<Vec<u8>>,
    /// The recorded CPM segments that the rebuilt ones equal, position by position.
    pub identical: usize,
    pub recorded: usize,
    /// `--from frames`: frames detected again, those whose detections equal the recorded ones
    /// exactly, and the detections matched one to one (same class, IoU >= 0.5) out of the
    /// recorded and the replayed ones.
    pub frames_redetected: usize,
    pub frames_exact: usize,
    pub detections_matched: usize,
    pub detections_recorded: usize,
    pub detections_replayed: usize,
}

impl ReplayReport {
    pub fn exact(&self) -> bool {
        self.identical == self.recorded && self.cpms.len() == self.recorded
    }
}

/// How a camera's frames get their detections again.
enum Detecting {
    /// The recorded detections, through the tracker alone.
    Recorded(Tracker),
    /// The detector again on the recorded images (the path's own tracker).
    Frames(Box<super::CameraPath>),
}

/// One camera's state in the replay.
struct CameraReplay {
    detecting: Detecting,
    projector: Projector,
    tracks: Vec<TrackState>,
    objects: Vec<RoadObject>,
    detections: Vec<Detection>,
    sensor_id: u8,
}

/// What a recording holds for replay.
struct Recording {
    session: Session,
    frames: Vec<FrameDetections>,
    cycles: Vec<CpmCycle>,
    cpms: Vec<Vec<u8>>,
    /// (camera, capture UTC ns) → the recorded image's bytes (JPEG or PNG).
    images: HashMap<(String, u64), Vec<u8>>,
}

/// One `foxglove.CompressedImage` message: its camera (the topic's first part) and the
/// encoded image's bytes.
fn image_message(path: &Path, n: usize, topic: &str, data: &[u8]) -> anyhow::Result<(String, Vec<u8>)> {
    use base64::Engine;
    let doc: serde_json::Value =
        serde_json::from_slice(data).map_err(|e| anyhow!("{}: message {n} on {topic}: {e}", path.display()))?;
    let camera = topic.trim_start_matches('/').split('/').next().unwrap_or("").to_string();
    let bytes = base64::engine::general_purpose::STANDARD
        .decode(doc["data"].as_str().unwrap_or(""))
        .map_err(|e| anyhow!("{}: message {n} on {topic}: {e}", path.display()))?;
    Ok((camera, bytes))
}

/// Every camera image of a recording, in log order: (camera, log time ns, encoded bytes).
pub fn recorded_images(path: &Path) -> anyhow::Result<Vec<(String, u64, Vec<u8>)>> {
    let mut out = Vec::new();
    for (n, (topic, schema, log_ns, data)) in v2x::recording::read_messages(path)?.into_iter().enumerate() {
        if schema == "foxglove.CompressedImage" {
            let (camera, bytes) = image_message(path, n, &topic, &data)?;
            out.push((camera, log_ns, bytes));
        }
    }
    Ok(out)
}

fn read_recording(path: &Path) -> anyhow::Result<Recording> {
    let (mut session, mut frames, mut cycles, mut cpms, mut images) =
        (None, Vec::new(), Vec::new(), Vec::new(), HashMap::new());
    for (n, (topic, schema, log_ns, data)) in v2x::recording::read_messages(path)?.into_iter().enumerate() {
        let bad = |e: serde_json::Error| anyhow!("{}: message {n} on {topic}: {e}", path.display());
        if topic == topics::SESSION {
            session = Some(serde_json::from_slice::<Session>(&data).map_err(bad)?);
        } else if topic == topics::CPM_CYCLE {
            cycles.push(serde_json::from_slice::<CpmCycle>(&data).map_err(bad)?);
        } else if topic == topics::CPM {
            cpms.push(data);
        } else if schema == "polecam.FrameDetections" {
            frames.push(serde_json::from_slice::<FrameDetections>(&data).map_err(bad)?);
        } else if schema == "foxglove.CompressedImage" {
            let (camera, bytes) = image_message(path, n, &topic, &data)?;
            images.insert((camera, log_ns), bytes);
        }
    }
    let session = session
        .ok_or_else(|| anyhow!("{}: no {} message: not a polecam recording", path.display(), topics::SESSION))?;
    Ok(Recording { session, frames, cycles, cpms, images })
}

/// The detector again on a recorded image of the frame's own size.
fn redetect(p: &mut super::CameraPath, bytes: &[u8], f: &FrameDetections, path: &Path) -> anyhow::Result<()> {
    use opencv::prelude::*;
    let buf = opencv::core::Vector::<u8>::from_slice(bytes);
    let img = opencv::imgcodecs::imdecode(&buf, opencv::imgcodecs::IMREAD_COLOR)?;
    if (img.cols() as u32, img.rows() as u32) != (f.width, f.height) {
        return Err(anyhow!("{}: camera '{}' frame {}: the recorded image is {}x{}, the frame was {}x{} (record.image_max_width scaled it): it cannot be detected again", path.display(), f.camera, f.frame, img.cols(), img.rows(), f.width, f.height));
    }
    let data = crate::capture::frame_bytes(&img).ok_or_else(|| {
        anyhow!("{}: camera '{}' frame {}: not an 8-bit colour image", path.display(), f.camera, f.frame)
    })?;
    p.detect(data, f.width, f.height).map_err(|e| anyhow!("camera '{}' frame {}: {e}", f.camera, f.frame))?;
    Ok(())
}

/// Exact equality and one-to-one matches (same class, IoU >= 0.5, greedy by confidence).
fn compare(replayed: &[Detection], recorded: &[Detection], r: &mut ReplayReport) {
    r.frames_redetected += 1;
    r.frames_exact += (replayed == recorded) as usize;
    r.detections_recorded += recorded.len();
    r.detections_replayed += replayed.len();
    let mut taken = vec![false; recorded.len()];
    for d in replayed {
        let best = recorded
            .iter()
            .enumerate()
            .filter(|(i, e)| !taken[*i] && e.class_id == d.class_id)
            .map(|(i, e)| (i, d.bbox.iou(&e.bbox)))
            .filter(|(_, iou)| *iou >= 0.5)
            .max_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((i, _)) = best {
            taken[i] = true;
            r.detections_matched += 1;
        }
    }
}

fn sha256_hex(path: &Path) -> anyhow::Result<String> {
    use sha2::Digest;
    let bytes = std::fs::read(path).with_context(|| format!("{}", path.display()))?;
    Ok(sha2::Sha256::digest(&bytes).iter().map(|b| format!("{b:02x}")).collect())
}

/// Replays a recording; see the module's documentation.
pub fn replay(path: &Path, opts: &ReplayOptions) -> anyhow::Result<ReplayReport> {
    let Recording { session, mut frames, mut cycles, cpms: recorded, images } = read_recording(path)?;
    let cfg = match &opts.config {
        Some(c) => Config::load(c)?,
        None => Config::from_toml(&session.config_text, &session.config_path).map_err(|e| {
            anyhow!("the config recorded in {} (from {}): {e}", path.display(), session.config_path.display())
        })?,
    };
    for c in &cfg.cameras {
        let want = session
            .calibration_sha256
            .get(&c.name)
            .ok_or_else(|| anyhow!("camera '{}' is not in the recording {}", c.name, path.display()))?;
        let have = sha256_hex(&c.calibration.path)?;
        if &have != want {
            return Err(anyhow!("camera '{}': calibration {} changed since the recording (SHA-256 {have}, recorded {want}): the replay would not be the recording's", c.name, c.calibration.path.display()));
        }
    }
    frames.sort_by_key(|f| f.landing);
    cycles.sort_by_key(|c| c.now_mono_ns);
    let ids = IdAllocator::shared();
    let horizon = cfg.tracker.max_lost_frames as u64 + 2;
    let mut cameras: HashMap<String, CameraReplay> = HashMap::new();
    for c in &cfg.cameras {
        let id = CameraId { name: Arc::from(c.name.as_str()), sensor_id: c.sensor_id };
        let detecting = if opts.from_frames {
            Detecting::Frames(Box::new(super::CameraPath::for_camera(&cfg, c, ids.clone())?))
        } else {
            Detecting::Recorded(Tracker::new(cfg.tracker.clone(), ids.clone()))
        };
        cameras.insert(
            c.name.clone(),
            CameraReplay {
                detecting,
                projector: Projector::new(id, c.calibration.clone(), c.heading_deg, &cfg.geometry, horizon),
                tracks: Vec::with_capacity(64),
                objects: Vec::with_capacity(64),
                detections: Vec::with_capacity(128),
                sensor_id: c.sensor_id,
            },
        );
    }
    // What a recording older than its labels does not say: the config's labels, else COCO's.
    let labels = crate::detect::Labels::for_model(&cfg.model, None).map_err(|e| anyhow!("{}: {e}", path.display()))?;
    let emit_cfg = cfg.emit_config();
    let table = ObjectTable::new();
    let stats = Mutex::new(EmitStats::default());
    let mut scratch = Scratch::new();
    // The recording's monotonic origin, here: every duration between two recorded instants is
    // the same number of nanoseconds as it was.
    let epoch = Instant::now() + Duration::from_secs(3600);
    let at = |ns: i64| {
        if ns >= 0 {
            epoch + Duration::from_nanos(ns as u64)
        } else {
            epoch - Duration::from_nanos(ns.unsigned_abs())
        }
    };
    let mut pcap = match &opts.pcap {
        Some(p) => Some(v2x::pcap::PcapWriter::create(p)?),
        None => None,
    };
    let source =
        v2x::framing::GnSource::new(emit_cfg.station_id, v2x::cam::station_type::ROAD_SIDE_UNIT, emit_cfg.pole)
            .with_position_accuracy_m(emit_cfg.pole.semi_major_m);
    let mut report = ReplayReport { recorded: recorded.len(), ..Default::default() };
    let mut next = 0;
    for cycle in &cycles {
        while next < frames.len() && frames[next].landing <= cycle.landing {
            let f = &frames[next];
            next += 1;
            let Some(cam) = cameras.get_mut(&f.camera) else {
                return Err(anyhow!(
                    "{}: frame {} of camera '{}', which the config does not have",
                    path.display(),
                    f.frame,
                    f.camera
                ));
            };
            let captured = CaptureTime {
                mono: at(f.mono_ns),
                utc: SystemTime::UNIX_EPOCH + Duration::from_nanos(f.utc_ns),
                stream_us: f.stream_us,
            };
            cam.detections.clear();
            cam.detections.extend(f.detections.iter().map(|d| d.detection(&labels)));
            let tracks: &[TrackState] = match &mut cam.detecting {
                Detecting::Recorded(tracker) => {
                    tracker.update(&cam.detections, captured, &mut cam.tracks);
                    &cam.tracks
                }
                Detecting::Frames(p) => {
                    match images.get(&(f.camera.clone(), f.utc_ns)) {
                        Some(bytes) => {
                            redetect(p, bytes, f, path)?;
                            compare(p.detections(), &cam.detections, &mut report);
                        }
                        None => p.set_detections(&cam.detections),
                    }
                    p.track(captured);
                    p.tracks()
                }
            };
            cam.projector.project(f.frame, captured, tracks, &mut cam.objects);
            table.update_frame(cam.sensor_id, f.seen(), captured, &cam.objects);
            report.frames += 1;
        }
        let sent = SystemTime::UNIX_EPOCH + Duration::from_nanos(cycle.sent_utc_ns);
        let built = emit::build_cycle(&emit_cfg, &table, at(cycle.now_mono_ns), sent, &stats, &mut scratch);
        report.cycles += 1;
        for seg in built.segments {
            if let Some(p) = pcap.as_mut() {
                p.record(sent, v2x::framing::MessageKind::Cpm, &seg, None, &source)?;
            }
            if recorded.get(report.cpms.len()) == Some(&seg) {
                report.identical += 1;
            }
            report.cpms.push(seg);
        }
    }
    Ok(report)
}
