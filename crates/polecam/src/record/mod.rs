//! Recording in MCAP (<https://mcap.dev>), the container Foxglove, ROS 2 and many AV teams read:
//! what the pole saw (per camera, JPEG frames as `foxglove.CompressedImage`, masked by
//! [`crate::privacy`]; the detections as `foxglove.ImageAnnotations`), what it made of it (the
//! road objects with their confidences, `polecam.RoadObjects`), and what it sent (every CPM's
//! UPER bytes and its JSON), plus its health — on one clock: a message's log time is the
//! capture time of the frame it is about (a CPM's: its reference capture), its publish time is
//! when it was made or sent.
//!
//! The recording is also the input of `polecam replay`: each frame's detections are stored
//! exactly (`polecam.FrameDetections`, with the frame's three clocks and its *landing number* —
//! the order in which the camera workers tracked and wrote into the object table), and each
//! CPM cycle's clock and the landing number it saw (`polecam.CpmCycle`). Replaying the frames
//! in landing order and each cycle after its landings reproduces the tracker's id allocation
//! across both cameras, the object table the scheduler read and so the same CPM bytes.
//!
//! The writer runs on its own thread behind a bounded drop-oldest queue: a slow disk loses
//! recorded messages (counted, [`RecordStats`]), never delays a frame or a CPM.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime};

use base64::Engine;
use serde::{Deserialize, Serialize};

use crate::emit::BuiltCycle;
use crate::output::object_json;
use crate::queue::{DropOldestQueue, PopError};
use crate::types::{CaptureTime, Detection, RoadObject};
use crate::validation::Problems;

/// `[record]`: where and how `polecam run` records (also `--record FILE.mcap`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordConfig {
    /// The MCAP file to write (`--record` overrides); none = no recording.
    #[serde(default)]
    pub path: Option<String>,
    /// Camera frames recorded per second and camera (0 = none; detections, objects and CPMs
    /// are recorded for every frame and cycle whatever this is).
    #[serde(default = "d_image_hz")]
    pub image_hz: f64,
    /// Recorded frames wider than this are scaled down (pixels).
    #[serde(default = "d_image_max_width")]
    pub image_max_width: u32,
    /// JPEG quality of the recorded frames (1..100).
    #[serde(default = "d_jpeg_quality")]
    pub jpeg_quality: i32,
    /// Messages waiting for the writer thread; the oldest is dropped when full.
    #[serde(default = "d_queue_messages")]
    pub queue_messages: usize,
}

fn d_image_hz() -> f64 {
    2.0
}
fn d_image_max_width() -> u32 {
    640
}
fn d_jpeg_quality() -> i32 {
    80
}
fn d_queue_messages() -> usize {
    4096
}

impl Default for RecordConfig {
    fn default() -> Self {
        Self { path: None, image_hz: d_image_hz(), image_max_width: d_image_max_width(), jpeg_quality: d_jpeg_quality(), queue_messages: d_queue_messages() }
    }
}

impl RecordConfig {
    pub fn validate(&self, p: &mut Problems) {
        if !(0.0..=60.0).contains(&self.image_hz) || !self.image_hz.is_finite() {
            p.push("record.image_hz", self.image_hz, "must be 0..60 frames per second per camera");
        }
        if self.image_max_width < 16 {
            p.push("record.image_max_width", self.image_max_width, "must be at least 16 pixels");
        }
        if !(1..=100).contains(&self.jpeg_quality) {
            p.push("record.jpeg_quality", self.jpeg_quality, "must be 1..100");
        }
        if self.queue_messages == 0 {
            p.push("record.queue_messages", self.queue_messages, "must be at least 1");
        }
    }
}

/// Topics and schema names (one place: the recorder writes them, replay and the tests read them).
pub mod topics {
    pub const SESSION: &str = "/polecam/session";
    pub const CPM: &str = "/cpm";
    pub const CPM_JSON: &str = "/cpm/json";
    pub const CPM_CYCLE: &str = "/cpm/cycle";
    pub const HEALTH: &str = "/health";
    pub fn image(camera: &str) -> String {
        format!("/{camera}/image")
    }
    pub fn annotations(camera: &str) -> String {
        format!("/{camera}/annotations")
    }
    pub fn detections(camera: &str) -> String {
        format!("/{camera}/detections")
    }
    pub fn objects(camera: &str) -> String {
        format!("/{camera}/objects")
    }
}

/// The session message: what replay needs to rebuild the pipeline that made the recording.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Session {
    pub polecam_version: String,
    /// The config file as it was read, and where (relative paths resolve from there).
    pub config_path: PathBuf,
    pub config_text: String,
    /// The command line's overrides of `[obu]` (framing matters to the pcap replay writes).
    pub framing: v2x::framing::Framing,
    /// SHA-256 of each camera's calibration file as loaded (camera name → hex).
    pub calibration_sha256: BTreeMap<String, String>,
    /// UTC of the recording's monotonic origin (ns since the Unix epoch).
    pub epoch_utc_ns: u64,
}

/// One frame's detections and clocks, exactly (f32 boxes round-trip through JSON).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FrameDetections {
    pub camera: String,
    pub frame: u64,
    /// Order of landing in the object table, over both cameras (1, 2, …).
    pub landing: u64,
    /// The capture's monotonic time, ns after the recording's origin.
    pub mono_ns: i64,
    pub utc_ns: u64,
    pub stream_us: i64,
    /// The frame's size (pixels): the detections' coordinates are in it.
    pub width: u32,
    pub height: u32,
    pub detections: Vec<RecordedDetection>,
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct RecordedDetection {
    pub x1: f32,
    pub y1: f32,
    pub x2: f32,
    pub y2: f32,
    pub confidence: f32,
    pub class_id: u32,
}

impl From<&Detection> for RecordedDetection {
    fn from(d: &Detection) -> Self {
        Self { x1: d.bbox.x1, y1: d.bbox.y1, x2: d.bbox.x2, y2: d.bbox.y2, confidence: d.confidence, class_id: d.class_id }
    }
}

impl From<&RecordedDetection> for Detection {
    fn from(d: &RecordedDetection) -> Self {
        Detection { bbox: crate::types::BBox { x1: d.x1, y1: d.y1, x2: d.x2, y2: d.y2 }, confidence: d.confidence, class_id: d.class_id }
    }
}

/// One CPM cycle's clock: when it snapshot the table (ns after the origin) and the last
/// landing it saw; `segments` CPMs were built (0: withheld).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CpmCycle {
    pub now_mono_ns: i64,
    pub landing: u64,
    pub segments: usize,
    pub sent_utc_ns: u64,
}

/// What the recorder has done.
#[derive(Debug, Default)]
pub struct RecordStats {
    pub messages: AtomicU64,
    pub bytes: AtomicU64,
    pub images: AtomicU64,
    pub write_errors: AtomicU64,
    /// CPU time of the writer thread (ns, from /proc at its end) and what recording cost the
    /// camera workers (ns of wall time: masking for the recorded frame, JPEG, the hand-over).
    pub writer_cpu_ns: AtomicU64,
    pub worker_ns: AtomicU64,
}

/// This thread's CPU time (user + system, ns), from /proc/thread-self/stat (clock ticks).
fn thread_cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/stat").ok()?;
    let f: Vec<&str> = s.rsplit_once(')')?.1.split_whitespace().collect();
    let ticks = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
    Some(ticks * 10_000_000) // USER_HZ = 100 on Linux
}

enum Item {
    Frame { record: FrameDetections, captured_utc_ns: u64, objects: Vec<RoadObject> },
    Image { camera: Arc<str>, utc_ns: u64, jpeg: Vec<u8> },
    Cycle { record: CpmCycle, reference_utc_ns: u64, segments: Vec<Vec<u8>>, json: Vec<u8> },
    Health { utc_ns: u64, json: String },
}

/// The recording handle the camera workers and the scheduler share.
#[derive(Clone)]
pub struct Recorder {
    queue: Arc<DropOldestQueue<Item>>,
    epoch: Instant,
    pub config: RecordConfig,
    pub stats: Arc<RecordStats>,
}

/// The writer thread; [`RecordingFile::finish`] closes the queue and writes the MCAP summary.
pub struct RecordingFile {
    path: PathBuf,
    thread: JoinHandle<anyhow::Result<()>>,
    recorder: Recorder,
}

pub fn utc_ns(t: SystemTime) -> u64 {
    t.duration_since(SystemTime::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

impl Recorder {
    /// Creates the file and starts the writer; `session` is written first.
    pub fn create(path: &Path, config: RecordConfig, mut session: Session) -> anyhow::Result<RecordingFile> {
        let file = File::create(path).map_err(|e| anyhow::anyhow!("--record {}: {e}", path.display()))?;
        let epoch = Instant::now();
        session.epoch_utc_ns = utc_ns(SystemTime::now());
        let mut sink = Sink::new(BufWriter::new(file))?;
        sink.json(topics::SESSION, "polecam.Session", session.epoch_utc_ns, session.epoch_utc_ns, &serde_json::to_vec(&session)?)?;
        let queue = DropOldestQueue::new(config.queue_messages);
        let recorder = Recorder { queue: queue.clone(), epoch, config, stats: Arc::new(RecordStats::default()) };
        let stats = recorder.stats.clone();
        let shown = path.to_owned();
        let thread = std::thread::Builder::new().name("record".into()).spawn(move || {
            loop {
                match queue.pop_timeout(Duration::from_millis(200)) {
                    Ok(item) => {
                        if let Err(e) = sink.item(item, &stats) {
                            if stats.write_errors.fetch_add(1, Ordering::Relaxed) == 0 {
                                tracing::warn!("recording {}: {e}", shown.display());
                            }
                        }
                    }
                    Err(PopError::Timeout) => {}
                    Err(PopError::Closed) => break,
                }
            }
            let finished = sink.finish().map_err(|e| anyhow::anyhow!("recording {}: {e}", shown.display()));
            stats.writer_cpu_ns.store(thread_cpu_ns().unwrap_or(0), Ordering::Relaxed);
            finished
        })?;
        Ok(RecordingFile { path: path.to_owned(), thread, recorder })
    }

    /// Monotonic time as ns after the recording's origin (negative before it).
    pub fn mono_ns(&self, t: Instant) -> i64 {
        match t.checked_duration_since(self.epoch) {
            Some(d) => d.as_nanos() as i64,
            None => -(self.epoch.saturating_duration_since(t).as_nanos() as i64),
        }
    }

    fn push(&self, item: Item) {
        // The oldest message goes when the writer falls behind; the queue counts it.
        let _ = self.queue.push(item);
    }

    /// Adds what recording cost a camera worker.
    pub fn worker_time(&self, took: Duration) {
        self.stats.worker_ns.fetch_add(took.as_nanos() as u64, Ordering::Relaxed);
    }

    /// Messages lost because the writer fell behind.
    pub fn dropped(&self) -> u64 {
        self.queue.dropped()
    }

    /// One frame: its detections (for replay and the annotations) and its road objects.
    pub fn frame(&self, camera: &str, frame: u64, landing: u64, captured: CaptureTime, size: (u32, u32), detections: &[Detection], objects: &[RoadObject]) {
        let record = FrameDetections {
            camera: camera.to_string(),
            frame,
            landing,
            mono_ns: self.mono_ns(captured.mono),
            utc_ns: utc_ns(captured.utc),
            stream_us: captured.stream_us,
            width: size.0,
            height: size.1,
            detections: detections.iter().map(RecordedDetection::from).collect(),
        };
        self.push(Item::Frame { captured_utc_ns: record.utc_ns, record, objects: objects.to_vec() });
    }

    /// A frame's JPEG (already masked and scaled by the caller).
    pub fn image(&self, camera: &Arc<str>, captured: CaptureTime, jpeg: Vec<u8>) {
        self.push(Item::Image { camera: camera.clone(), utc_ns: utc_ns(captured.utc), jpeg });
    }

    /// One CPM cycle: its clock, the landing it saw, and what it built (no segments: withheld).
    pub fn cycle(&self, now: Instant, sent: SystemTime, built: &BuiltCycle, json: &[u8]) {
        let record = CpmCycle { now_mono_ns: self.mono_ns(now), landing: built.landing, segments: built.segments.len(), sent_utc_ns: utc_ns(sent) };
        self.push(Item::Cycle { record, reference_utc_ns: utc_ns(built.reference.utc), segments: built.segments.clone(), json: json.to_vec() });
    }

    pub fn health(&self, json: String) {
        self.push(Item::Health { utc_ns: utc_ns(SystemTime::now()), json });
    }
}

impl RecordingFile {
    pub fn recorder(&self) -> &Recorder {
        &self.recorder
    }

    /// Writes what is queued and the MCAP summary; returns the file's path.
    pub fn finish(self) -> anyhow::Result<PathBuf> {
        self.recorder.queue.close();
        self.thread.join().map_err(|_| anyhow::anyhow!("the recording thread panicked"))??;
        let dropped = self.recorder.dropped();
        if dropped > 0 {
            tracing::warn!("recording {}: {dropped} messages dropped (the writer fell behind)", self.path.display());
        }
        Ok(self.path)
    }
}

/// The MCAP writer with its schemas and channels, registered on first use.
struct Sink {
    w: mcap::Writer<BufWriter<File>>,
    channels: HashMap<String, u16>,
    schemas: HashMap<&'static str, u16>,
    sequence: u32,
    buf: Vec<u8>,
}

/// Foxglove's JSON schemas for the well-known messages the recording uses
/// (<https://docs.foxglove.dev/docs/visualization/message-schemas>), reduced to the fields written.
fn schema_of(name: &str) -> &'static str {
    match name {
        "foxglove.CompressedImage" => r#"{"type":"object","title":"foxglove.CompressedImage","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},"frame_id":{"type":"string"},"data":{"type":"string","contentEncoding":"base64"},"format":{"type":"string"}}}"#,
        "foxglove.ImageAnnotations" => r#"{"type":"object","title":"foxglove.ImageAnnotations","properties":{"points":{"type":"array","items":{"type":"object","properties":{"timestamp":{"type":"object"},"type":{"type":"integer"},"points":{"type":"array"},"outline_color":{"type":"object"},"thickness":{"type":"number"}}}},"texts":{"type":"array","items":{"type":"object","properties":{"timestamp":{"type":"object"},"position":{"type":"object"},"text":{"type":"string"},"font_size":{"type":"number"},"text_color":{"type":"object"},"background_color":{"type":"object"}}}}}}"#,
        _ => r#"{"type":"object"}"#,
    }
}

fn stamp(ns: u64) -> serde_json::Value {
    serde_json::json!({ "sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000 })
}

impl Sink {
    fn new(out: BufWriter<File>) -> anyhow::Result<Self> {
        let opts = mcap::WriteOptions::new().compression(None).profile("polecam").library(concat!("polecam ", env!("CARGO_PKG_VERSION")));
        Ok(Self { w: opts.create(out)?, channels: HashMap::new(), schemas: HashMap::new(), sequence: 0, buf: Vec::with_capacity(64 * 1024) })
    }

    fn channel(&mut self, topic: &str, schema: &'static str, encoding: &str) -> anyhow::Result<u16> {
        if let Some(&c) = self.channels.get(topic) {
            return Ok(c);
        }
        let schema_id = match self.schemas.get(schema) {
            Some(&s) => s,
            None if encoding == "json" => {
                let s = self.w.add_schema(schema, "jsonschema", schema_of(schema).as_bytes())?;
                self.schemas.insert(schema, s);
                s
            }
            // Raw bytes: the schema names the message, its definition is the ETSI ASN.1 module.
            None => {
                let s = self.w.add_schema(schema, "", &[])?;
                self.schemas.insert(schema, s);
                s
            }
        };
        let c = self.w.add_channel(schema_id, topic, encoding, &BTreeMap::new())?;
        self.channels.insert(topic.to_string(), c);
        Ok(c)
    }

    fn write(&mut self, topic: &str, schema: &'static str, encoding: &str, log_ns: u64, publish_ns: u64, data: &[u8]) -> anyhow::Result<()> {
        let channel_id = self.channel(topic, schema, encoding)?;
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader { channel_id, sequence: self.sequence, log_time: log_ns, publish_time: publish_ns };
        self.w.write_to_known_channel(&header, data)?;
        Ok(())
    }

    fn json(&mut self, topic: &str, schema: &'static str, log_ns: u64, publish_ns: u64, data: &[u8]) -> anyhow::Result<()> {
        self.write(topic, schema, "json", log_ns, publish_ns, data)
    }

    fn item(&mut self, item: Item, stats: &RecordStats) -> anyhow::Result<()> {
        let now = utc_ns(SystemTime::now());
        let mut buf = std::mem::take(&mut self.buf);
        let mut bytes = 0;
        let result = (|| -> anyhow::Result<()> {
            match item {
                Item::Frame { record, captured_utc_ns, objects } => {
                    buf.clear();
                    serde_json::to_writer(&mut buf, &record)?;
                    bytes += buf.len();
                    self.json(&topics::detections(&record.camera), "polecam.FrameDetections", captured_utc_ns, now, &buf)?;
                    buf.clear();
                    serde_json::to_writer(&mut buf, &annotations(&record))?;
                    bytes += buf.len();
                    self.json(&topics::annotations(&record.camera), "foxglove.ImageAnnotations", captured_utc_ns, now, &buf)?;
                    buf.clear();
                    let objs: Vec<serde_json::Value> = objects.iter().map(object_json).collect();
                    serde_json::to_writer(&mut buf, &serde_json::json!({ "timestamp": stamp(captured_utc_ns), "camera": record.camera, "frame": record.frame, "objects": objs }))?;
                    bytes += buf.len();
                    self.json(&topics::objects(&record.camera), "polecam.RoadObjects", captured_utc_ns, now, &buf)?;
                }
                Item::Image { camera, utc_ns, jpeg } => {
                    buf.clear();
                    let data = base64::engine::general_purpose::STANDARD.encode(&jpeg);
                    serde_json::to_writer(&mut buf, &serde_json::json!({ "timestamp": stamp(utc_ns), "frame_id": &*camera, "data": data, "format": "jpeg" }))?;
                    bytes += buf.len();
                    self.json(&topics::image(&camera), "foxglove.CompressedImage", utc_ns, now, &buf)?;
                    stats.images.fetch_add(1, Ordering::Relaxed);
                }
                Item::Cycle { record, reference_utc_ns, segments, json } => {
                    buf.clear();
                    serde_json::to_writer(&mut buf, &record)?;
                    bytes += buf.len();
                    self.json(topics::CPM_CYCLE, "polecam.CpmCycle", reference_utc_ns, record.sent_utc_ns, &buf)?;
                    for s in &segments {
                        bytes += s.len();
                        // The CPM exactly as sent (UPER, TS 103 324 V2.1.1), its schema the ETSI module.
                        self.write(topics::CPM, "etsi.CPM-PDU-Descriptions.CollectivePerceptionMessage", "etsi-uper", reference_utc_ns, record.sent_utc_ns, s)?;
                    }
                    if !json.is_empty() {
                        bytes += json.len();
                        self.json(topics::CPM_JSON, "polecam.Cpm", reference_utc_ns, record.sent_utc_ns, &json)?;
                    }
                }
                Item::Health { utc_ns, json } => {
                    bytes += json.len();
                    self.json(topics::HEALTH, "polecam.Health", utc_ns, utc_ns, json.as_bytes())?;
                }
            }
            Ok(())
        })();
        self.buf = buf;
        stats.messages.fetch_add(1, Ordering::Relaxed);
        stats.bytes.fetch_add(bytes as u64, Ordering::Relaxed);
        result
    }

    fn finish(mut self) -> anyhow::Result<()> {
        self.w.finish()?;
        Ok(())
    }
}

/// The detections as Foxglove image annotations: a box outline and a label per detection.
fn annotations(r: &FrameDetections) -> serde_json::Value {
    let ts = stamp(r.utc_ns);
    let colour = serde_json::json!({ "r": 1.0, "g": 0.6, "b": 0.0, "a": 1.0 });
    let points: Vec<serde_json::Value> = r
        .detections
        .iter()
        .map(|d| {
            serde_json::json!({
                "timestamp": ts, "type": 2, // LINE_LOOP
                "points": [{"x": d.x1, "y": d.y1}, {"x": d.x2, "y": d.y1}, {"x": d.x2, "y": d.y2}, {"x": d.x1, "y": d.y2}],
                "outline_color": colour, "thickness": 2.0,
            })
        })
        .collect();
    let texts: Vec<serde_json::Value> = r
        .detections
        .iter()
        .map(|d| {
            serde_json::json!({
                "timestamp": ts, "position": {"x": d.x1, "y": d.y1 - 2.0},
                "text": format!("{} {:.2}", crate::types::class_name(d.class_id), d.confidence),
                "font_size": 12.0, "text_color": {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0}, "background_color": {"r": 0.0, "g": 0.0, "b": 0.0, "a": 0.6},
            })
        })
        .collect();
    serde_json::json!({ "points": points, "texts": texts })
}
