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
//! The writer ([`v2x::recording`]) runs on its own thread behind a bounded drop-oldest queue:
//! a slow disk loses recorded messages (counted), never delays a frame or a CPM; the JSON is
//! serialised there too, not on the camera workers.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime};
use v2x::road_class::RoadClass;

use base64::Engine;
use serde::{Deserialize, Serialize};
use v2x::recording::{stamp, utc_ns, McapSink, RecordStats, RecordingHandle, RecordingThread};

use crate::emit::BuiltCycle;
use crate::output::object_json;
use crate::types::{CaptureTime, Detection, RoadObject};
use crate::validation::Problems;

/// `[record]`: where and how `polecam run` records (also `--record FILE.mcap`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecordConfig {
    /// The MCAP file to write (`--record` overrides); none = no recording.
    pub path: Option<String>,
    /// Camera frames recorded per second and camera (0 = none; detections, objects and CPMs
    /// are recorded for every frame and cycle whatever this is).
    pub image_hz: f64,
    /// Recorded frames wider than this are scaled down (pixels).
    pub image_max_width: u32,
    /// JPEG quality of the recorded frames (1..100).
    pub jpeg_quality: i32,
    /// `"jpeg"` (the default) or `"png"`: lossless, so that `polecam replay --from frames`
    /// re-detects exactly what the pole detected (with `privacy = "off"`: a masked frame is
    /// not the frame the detector saw).
    pub image_format: ImageFormat,
    /// Messages waiting for the writer thread; the oldest is dropped when full.
    pub queue_messages: usize,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ImageFormat {
    #[default]
    Jpeg,
    Png,
}

impl ImageFormat {
    /// OpenCV's encoder extension, and Foxglove's `format`.
    pub fn extension(self) -> &'static str {
        match self {
            Self::Jpeg => ".jpg",
            Self::Png => ".png",
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Jpeg => "jpeg",
            Self::Png => "png",
        }
    }
}

impl Default for RecordConfig {
    fn default() -> Self {
        Self {
            path: Default::default(),
            image_hz: 2.0,
            image_max_width: 640,
            jpeg_quality: 80,
            image_format: Default::default(),
            queue_messages: 4096,
        }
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
    /// The camera's image fault standing at this frame ([`crate::capture::diagnosis`]): its
    /// region is not claimed in the CPMs meanwhile, and replay does the same.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image_fault: Option<String>,
    /// While partly covered: the share of the frame's width still seen, [from, to].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seen_span: Option<[f64; 2]>,
}

impl FrameDetections {
    /// What the camera saw of its view at this frame, as the pipeline judged it.
    pub fn seen(&self) -> Option<crate::types::SeenSpan> {
        match (&self.image_fault, self.seen_span) {
            (None, _) => Some(crate::types::SeenSpan::FULL),
            (Some(_), Some([from, to])) => Some(crate::types::SeenSpan { from, to }),
            (Some(_), None) => None,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RecordedDetection {
    pub x1: f32,
    pub y1: f32,
    pub x2: f32,
    pub y2: f32,
    pub confidence: f32,
    pub class_id: u32,
    /// The model's label and its road class as the detector mapped them (a recording made
    /// before they were recorded has neither: replay maps `class_id` with the config's labels).
    #[serde(default)]
    pub label: Option<std::borrow::Cow<'static, str>>,
    #[serde(default)]
    pub road_class: Option<RoadClass>,
}

impl From<&Detection> for RecordedDetection {
    fn from(d: &Detection) -> Self {
        Self {
            x1: d.bbox.x1,
            y1: d.bbox.y1,
            x2: d.bbox.x2,
            y2: d.bbox.y2,
            confidence: d.confidence,
            class_id: d.class_id,
            label: Some(std::borrow::Cow::Borrowed(d.label)),
            road_class: d.class,
        }
    }
}

impl RecordedDetection {
    /// The detection again; `labels` name what the recording does not (an older one).
    pub fn detection(&self, labels: &crate::detect::Labels) -> Detection {
        let (class, label) = match &self.label {
            Some(l) => (self.road_class, crate::detect::labels::intern(l)),
            None => (labels.road_class(self.class_id), labels.name(self.class_id)),
        };
        Detection {
            bbox: crate::types::BBox { x1: self.x1, y1: self.y1, x2: self.x2, y2: self.y2 },
            confidence: self.confidence,
            class_id: self.class_id,
            class,
            label,
        }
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

/// The recording handle the camera workers and the scheduler share.
#[derive(Clone)]
pub struct Recorder {
    handle: RecordingHandle,
    epoch: Instant,
    pub config: RecordConfig,
}

/// The writer thread; [`RecordingFile::finish`] writes what is queued and the MCAP summary.
pub struct RecordingFile {
    thread: RecordingThread,
    recorder: Recorder,
}

impl Recorder {
    /// Creates the file and starts the writer; `session` is written first.
    pub fn create(path: &Path, config: RecordConfig, mut session: Session) -> anyhow::Result<RecordingFile> {
        let epoch = Instant::now();
        session.epoch_utc_ns = utc_ns(SystemTime::now());
        let first: v2x::recording::Job = Box::new(move |sink: &mut McapSink| {
            sink.json(topics::SESSION, "polecam.Session", session.epoch_utc_ns, session.epoch_utc_ns, &session)
        });
        let thread = RecordingThread::create(path, "polecam", config.queue_messages, first)
            .map_err(|e| anyhow::anyhow!("--record {e}"))?;
        let recorder = Recorder { handle: thread.handle().clone(), epoch, config };
        Ok(RecordingFile { thread, recorder })
    }

    pub fn stats(&self) -> &Arc<RecordStats> {
        &self.handle.stats
    }

    /// Monotonic time as ns after the recording's origin (negative before it).
    pub fn mono_ns(&self, t: Instant) -> i64 {
        match t.checked_duration_since(self.epoch) {
            Some(d) => d.as_nanos() as i64,
            None => -(self.epoch.saturating_duration_since(t).as_nanos() as i64),
        }
    }

    /// Adds what recording cost a camera worker.
    pub fn worker_time(&self, took: Duration) {
        self.handle.producer_time(took);
    }

    /// One frame: its detections (for replay and the annotations) and its road objects.
    #[allow(clippy::too_many_arguments)]
    pub fn frame(
        &self,
        camera: &str,
        frame: u64,
        landing: u64,
        captured: CaptureTime,
        size: (u32, u32),
        detections: &[Detection],
        objects: &[RoadObject],
        image_fault: Option<crate::capture::diagnosis::ImageFault>,
        seen: Option<crate::types::SeenSpan>,
    ) {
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
            image_fault: image_fault.map(|f| f.name().to_string()),
            seen_span: seen.filter(|s| !s.is_full() && image_fault.is_some()).map(|s| [s.from, s.to]),
        };
        let objects = objects.to_vec();
        self.handle.submit(Box::new(move |sink: &mut McapSink| {
            let (t, now) = (record.utc_ns, utc_ns(SystemTime::now()));
            let mut n = sink.json(&topics::detections(&record.camera), "polecam.FrameDetections", t, now, &record)?;
            n += sink.json(&topics::annotations(&record.camera), "foxglove.ImageAnnotations", t, now, &annotations(&record))?;
            let objs: Vec<serde_json::Value> = objects.iter().map(object_json).collect();
            n += sink.json(&topics::objects(&record.camera), "polecam.RoadObjects", t, now, &serde_json::json!({ "timestamp": stamp(t), "camera": record.camera, "frame": record.frame, "objects": objs }))?;
            Ok(n)
        }));
    }

    /// A frame's JPEG or PNG (already masked and scaled by the caller).
    pub fn image(&self, camera: &Arc<str>, captured: CaptureTime, jpeg: Vec<u8>) {
        let (camera, t, format) = (camera.clone(), utc_ns(captured.utc), self.config.image_format.name());
        let stats = self.handle.stats.clone();
        self.handle.submit(Box::new(move |sink: &mut McapSink| {
            let data = base64::engine::general_purpose::STANDARD.encode(&jpeg);
            let n = sink.json(
                &topics::image(&camera),
                "foxglove.CompressedImage",
                t,
                utc_ns(SystemTime::now()),
                &serde_json::json!({ "timestamp": stamp(t), "frame_id": &*camera, "data": data, "format": format }),
            )?;
            stats.images.fetch_add(1, Ordering::Relaxed);
            Ok(n)
        }));
    }

    /// One CPM cycle: its clock, the landing it saw, and what it built (no segments: withheld).
    pub fn cycle(&self, now: Instant, sent: SystemTime, built: &BuiltCycle, json: &[u8]) {
        let record = CpmCycle {
            now_mono_ns: self.mono_ns(now),
            landing: built.landing,
            segments: built.segments.len(),
            sent_utc_ns: utc_ns(sent),
        };
        let (reference_ns, segments, json) = (utc_ns(built.reference.utc), built.segments.clone(), json.to_vec());
        self.handle.submit(Box::new(move |sink: &mut McapSink| {
            let mut n = sink.json(topics::CPM_CYCLE, "polecam.CpmCycle", reference_ns, record.sent_utc_ns, &record)?;
            for s in &segments {
                // The CPM exactly as sent (UPER, TS 103 324 V2.1.1), its schema the ETSI module's type.
                n += sink.write(
                    topics::CPM,
                    "etsi.CPM-PDU-Descriptions.CollectivePerceptionMessage",
                    "etsi-uper",
                    reference_ns,
                    record.sent_utc_ns,
                    s,
                )?;
            }
            if !json.is_empty() {
                n += sink.write(topics::CPM_JSON, "polecam.Cpm", "json", reference_ns, record.sent_utc_ns, &json)?;
            }
            Ok(n)
        }));
    }

    pub fn health(&self, json: String) {
        let t = utc_ns(SystemTime::now());
        self.handle.submit(Box::new(move |sink: &mut McapSink| {
            sink.write(topics::HEALTH, "polecam.Health", "json", t, t, json.as_bytes())
        }));
    }
}

impl RecordingFile {
    pub fn recorder(&self) -> &Recorder {
        &self.recorder
    }

    /// Writes what is queued and the MCAP summary; returns the file's path.
    pub fn finish(self) -> anyhow::Result<PathBuf> {
        self.thread.finish()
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
                "text": format!("{} {:.2}", d.label.as_deref().unwrap_or("?"), d.confidence),
                "font_size": 12.0, "text_color": {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0}, "background_color": {"r": 0.0, "g": 0.0, "b": 0.0, "a": 0.6},
            })
        })
        .collect();
    serde_json::json!({ "points": points, "texts": texts })
}
