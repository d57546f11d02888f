//! Capture: one source per camera, each on its own thread, pushing stamped frames into a
//! bounded drop-oldest queue. Frame buffers come from a small pool and go back to it after
//! inference, so steady-state capture allocates nothing.
//!
//! Sources: a video file, a V4L2 device (the D455 colour stream is UVC), a GStreamer pipeline
//! (Jetson hardware decode), a directory of images, and, behind the `realsense` feature, the
//! RealSense SDK. Timestamps: live sources are stamped when the frame is read; file and image
//! sources are stamped with their own timeline (start + presentation time), so speeds stay
//! right when a file is played faster than real time.

pub mod diagnosis;
mod opencv_source;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, Sender};
use opencv::core as cv_core;
use opencv::prelude::*;

pub use opencv_source::{ImageDirSource, OpenCvSource};

use serde::Deserialize;

use crate::queue::DropOldestQueue;
use crate::types::{CaptureTime, Frame};
use crate::validation::{quoted, Problems};

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, tag = "kind", rename_all = "lowercase")]
pub enum SourceConfig {
    File {
        path: String,
        /// Play at the file's own frame rate (live-like); false = as fast as possible.
        #[serde(default = "default_file_realtime")]
        realtime: bool,
        #[serde(default, rename = "loop")]
        looping: bool,
    },
    V4l2 {
        device: String,
        #[serde(default = "default_width")]
        width: u32,
        #[serde(default = "default_height")]
        height: u32,
        #[serde(default = "default_fps")]
        fps: f64,
        #[serde(default = "default_fourcc")]
        fourcc: String,
    },
    Gstreamer {
        pipeline: String,
    },
    Images {
        dir: String,
        #[serde(default = "default_images_fps")]
        fps: f64,
        #[serde(default)]
        realtime: bool,
    },
    #[cfg(feature = "realsense")]
    Realsense {
        serial: String,
    },
}
fn default_width() -> u32 {
    1280
}
fn default_height() -> u32 {
    720
}
fn default_file_realtime() -> bool {
    true
}
fn default_fps() -> f64 {
    30.0
}
fn default_fourcc() -> String {
    "YUYV".into()
}
fn default_images_fps() -> f64 {
    10.0
}

impl SourceConfig {
    /// Checks `<key>` (a camera's `source`); `resolve` turns a configured path into a file path.
    pub fn validate(&self, key: &str, resolve: &dyn Fn(&str) -> PathBuf, problems: &mut Problems) {
        match self {
            SourceConfig::File { path, .. } => {
                let f = resolve(path);
                problems.require(
                    f.is_file(),
                    format!("{key}.path"),
                    quoted(path),
                    format!("no video file at {}", f.display()),
                );
            }
            SourceConfig::Images { dir, fps, .. } => {
                problems.require(resolve(dir).is_dir(), format!("{key}.dir"), quoted(dir), "not a directory");
                problems.require(*fps > 0.0, format!("{key}.fps"), fps, "must be positive");
            }
            SourceConfig::V4l2 { fourcc, .. } => {
                problems.require(
                    fourcc.len() == 4,
                    format!("{key}.fourcc"),
                    quoted(fourcc),
                    "a FOURCC has exactly 4 characters",
                );
            }
            SourceConfig::Gstreamer { pipeline } => {
                problems.require(
                    pipeline.contains("appsink"),
                    format!("{key}.pipeline"),
                    quoted(pipeline),
                    "an OpenCV GStreamer pipeline must end in appsink",
                );
            }
            #[cfg(feature = "realsense")]
            SourceConfig::Realsense { .. } => {}
        }
    }

    /// `(realtime, looping)` of this source.
    pub fn pacing(&self) -> (bool, bool) {
        match self {
            SourceConfig::File { realtime, looping, .. } => (*realtime, *looping),
            SourceConfig::Images { realtime, .. } => (*realtime, false),
            _ => (false, false),
        }
    }

    /// Whether this is a live device or stream rather than a recording.
    pub fn is_live(&self) -> bool {
        matches!(self, SourceConfig::V4l2 { .. } | SourceConfig::Gstreamer { .. })
    }
}

#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    #[error("{source_name}: cannot open: {why}")]
    Open { source_name: String, why: String },
    #[error("{source_name}: read failed: {why}")]
    Read { source_name: String, why: String },
}

/// What the source says about the time of the frame it just read.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FrameTime {
    /// A live source: stamp it now.
    Live,
    /// Position in the source's own timeline (file PTS, image index / fps).
    Media(Duration),
}

/// A source of BGR frames.
pub trait FrameSource: Send {
    /// Reads the next frame into `mat` (reusing its buffer). `Ok(None)` = end of stream.
    fn read(&mut self, mat: &mut cv_core::Mat) -> Result<Option<FrameTime>, CaptureError>;
    /// Opens the source again (end of a looped file, a device that came back).
    fn reopen(&mut self) -> Result<(), CaptureError>;
    /// Frames per second the source claims, if any.
    fn nominal_fps(&self) -> Option<f64>;
    /// Total frames, if known (files, image folders).
    fn frame_count(&self) -> Option<u64>;
    fn describe(&self) -> String;
    /// Whether this source is live (device, network stream) rather than a recording.
    fn is_live(&self) -> bool;
}

/// Counters of one capture thread.
#[derive(Debug, Default)]
pub struct CaptureStats {
    pub frames_read: AtomicU64,
    pub read_errors: AtomicU64,
    pub reopen_attempts: AtomicU64,
    /// Set while the source is failing (health: degraded).
    pub failing: AtomicBool,
    pub ended: AtomicBool,
}

pub struct CaptureOptions {
    /// Pace a recording at its nominal rate (live-like).
    pub realtime: bool,
    pub looping: bool,
    pub max_frames: Option<u64>,
    /// Wait for the consumer instead of dropping the oldest frame (recordings played as fast
    /// as possible). Live and real-time sources always drop the oldest.
    pub lossless: bool,
    /// Longest wait between reopen attempts of a failing live source.
    pub max_backoff: Duration,
}

/// A pool of frame buffers shared by a capture thread and its consumer.
#[derive(Clone)]
pub struct FramePool {
    tx: Sender<cv_core::Mat>,
    rx: Receiver<cv_core::Mat>,
}

impl FramePool {
    pub fn new(size: usize) -> Self {
        let (tx, rx) = crossbeam_channel::bounded(size);
        Self { tx, rx }
    }
    pub fn take(&self) -> cv_core::Mat {
        self.rx.try_recv().unwrap_or_default()
    }
    pub fn give_back(&self, m: cv_core::Mat) {
        let _ = self.tx.try_send(m);
    }
}

/// Starts the capture thread of one camera.
pub fn spawn_capture(
    name: String,
    mut source: Box<dyn FrameSource>,
    opts: CaptureOptions,
    queue: Arc<DropOldestQueue<Frame>>,
    pool: FramePool,
    stop: Arc<AtomicBool>,
    stats: Arc<CaptureStats>,
) -> std::io::Result<JoinHandle<()>> {
    // The thread's log lines carry the camera's name through its span (`camera{name=left}:`),
    // a child of the unit's.
    let span = tracing::info_span!("camera", name = %name);
    std::thread::Builder::new().name(format!("capture-{name}")).spawn(move || {
        let _span = span.entered();
        let start = CaptureTime::now();
        // Offset added to media time after each loop of a file.
        let mut loop_offset = Duration::ZERO;
        let mut last_media = Duration::ZERO;
        let mut index = 0u64;
        let mut backoff = Duration::from_millis(100);
        let fps = source.nominal_fps().filter(|f| *f > 0.0 && f.is_finite());
        let mut consecutive_errors = 0u32;
        while !stop.load(Ordering::Relaxed) && opts.max_frames.is_none_or(|m| index < m) {
            let mut mat = pool.take();
            match source.read(&mut mat) {
                Ok(Some(t)) => {
                    consecutive_errors = 0;
                    stats.failing.store(false, Ordering::Relaxed);
                    backoff = Duration::from_millis(100);
                    let captured = match t {
                        FrameTime::Live => {
                            let now = CaptureTime::now();
                            CaptureTime {
                                stream_us: now.mono.saturating_duration_since(start.mono).as_micros() as i64,
                                ..now
                            }
                        }
                        FrameTime::Media(d) => {
                            last_media = d;
                            let at = loop_offset + d;
                            // Live-like playback: hand the frame over when its time comes.
                            if opts.realtime {
                                let due = start.mono + at;
                                let now = Instant::now();
                                if due > now {
                                    std::thread::sleep(due - now);
                                }
                            }
                            CaptureTime::after(&start, at)
                        }
                    };
                    stats.frames_read.fetch_add(1, Ordering::Relaxed);
                    let frame = Frame { index, captured, image: mat };
                    if opts.lossless {
                        if queue.push_wait(frame).is_err() {
                            break;
                        }
                    } else if let Some(evicted) = queue.push(frame) {
                        pool.give_back(evicted.image);
                    }
                    index += 1;
                }
                Ok(None) => {
                    pool.give_back(mat);
                    if opts.looping && !source.is_live() {
                        loop_offset += last_media + Duration::from_secs_f64(1.0 / fps.unwrap_or(25.0));
                        if let Err(e) = source.reopen() {
                            tracing::error!("{e}; capture stops");
                            break;
                        }
                        continue;
                    }
                    if source.is_live() {
                        // A live stream that ends has failed: retry like a read error.
                        stats.failing.store(true, Ordering::Relaxed);
                        retry(source.as_mut(), &stats, &mut backoff, opts.max_backoff, &stop);
                        continue;
                    }
                    tracing::info!("end of {} after {index} frames", source.describe());
                    break;
                }
                Err(e) => {
                    pool.give_back(mat);
                    stats.read_errors.fetch_add(1, Ordering::Relaxed);
                    tracing::warn!("{e}");
                    if source.is_live() {
                        stats.failing.store(true, Ordering::Relaxed);
                        retry(source.as_mut(), &stats, &mut backoff, opts.max_backoff, &stop);
                    } else {
                        // A recording: skip the bad frame (reopening would start it over), but
                        // give up on one that keeps failing.
                        consecutive_errors += 1;
                        if consecutive_errors > 10 {
                            tracing::error!("{} keeps failing; capture stops", source.describe());
                            break;
                        }
                        continue;
                    }
                }
            }
        }
        stats.ended.store(true, Ordering::Relaxed);
        queue.close();
    })
}

fn retry(source: &mut dyn FrameSource, stats: &CaptureStats, backoff: &mut Duration, max: Duration, stop: &AtomicBool) {
    let until = Instant::now() + *backoff;
    while Instant::now() < until && !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(20));
    }
    stats.reopen_attempts.fetch_add(1, Ordering::Relaxed);
    match source.reopen() {
        Ok(()) => tracing::info!("{} reopened", source.describe()),
        Err(e) => tracing::debug!("{e}"),
    }
    *backoff = (*backoff * 2).min(max);
}

/// Opens the configured source of a camera.
pub fn open_source(
    cfg: &SourceConfig,
    resolve: impl Fn(&str) -> PathBuf,
) -> Result<Box<dyn FrameSource>, CaptureError> {
    use SourceConfig as S;
    Ok(match cfg {
        S::File { path, .. } => Box::new(OpenCvSource::file(&resolve(path))?),
        S::V4l2 { device, width, height, fps, fourcc } => {
            Box::new(OpenCvSource::v4l2(device, *width, *height, *fps, fourcc)?)
        }
        S::Gstreamer { pipeline } => Box::new(OpenCvSource::gstreamer(pipeline)?),
        S::Images { dir, fps, .. } => Box::new(ImageDirSource::open(&resolve(dir), *fps)?),
        #[cfg(feature = "realsense")]
        S::Realsense { serial } => {
            return Err(CaptureError::Open {
                source_name: format!("realsense:{serial}"),
                why: "the RealSense SDK source needs librealsense2, which this build does not link".into(),
            })
        }
    })
}

/// Continuous BGR bytes of a frame.
pub fn frame_bytes(m: &cv_core::Mat) -> Option<&[u8]> {
    if m.empty() || m.typ() != cv_core::CV_8UC3 || !m.is_continuous() {
        return None;
    }
    m.data_bytes().ok()
}

#[cfg(test)]
mod fault_tests {
    //! A camera that drops out and comes back. No device can be unplugged here, so a scripted
    //! source stands in for the V4L2 device: it behaves as OpenCV does when the cable goes
    //! (reads fail, reopening fails) and when it is back (reopen succeeds, frames flow).
    use super::*;
    use std::sync::Mutex;

    struct Flaky {
        down: Arc<Mutex<bool>>,
    }

    impl FrameSource for Flaky {
        fn read(&mut self, mat: &mut cv_core::Mat) -> Result<Option<FrameTime>, CaptureError> {
            if *self.down.lock().unwrap() {
                return Err(CaptureError::Read { source_name: "flaky".into(), why: "device gone".into() });
            }
            *mat = cv_core::Mat::new_rows_cols_with_default(4, 4, cv_core::CV_8UC3, cv_core::Scalar::all(0.0)).unwrap();
            std::thread::sleep(Duration::from_millis(10));
            Ok(Some(FrameTime::Live))
        }
        fn reopen(&mut self) -> Result<(), CaptureError> {
            if *self.down.lock().unwrap() {
                Err(CaptureError::Open { source_name: "flaky".into(), why: "no such device".into() })
            } else {
                Ok(())
            }
        }
        fn nominal_fps(&self) -> Option<f64> {
            Some(100.0)
        }
        fn frame_count(&self) -> Option<u64> {
            None
        }
        fn describe(&self) -> String {
            "flaky device".into()
        }
        fn is_live(&self) -> bool {
            true
        }
    }

    #[test]
    fn a_failed_source_is_retried_and_resumes_within_two_seconds() {
        let down = Arc::new(Mutex::new(false));
        let queue = DropOldestQueue::new(2);
        let stats = Arc::new(CaptureStats::default());
        let stop = Arc::new(AtomicBool::new(false));
        let h = spawn_capture(
            "test".into(),
            Box::new(Flaky { down: down.clone() }),
            CaptureOptions {
                realtime: false,
                looping: false,
                max_frames: None,
                lossless: false,
                max_backoff: Duration::from_secs(1),
            },
            queue.clone(),
            FramePool::new(4),
            stop.clone(),
            stats.clone(),
        )
        .unwrap();
        std::thread::sleep(Duration::from_millis(200));
        assert!(stats.frames_read.load(Ordering::Relaxed) > 5);
        // The cable goes for 3 s: reads fail, the thread backs off (100 ms … 1 s) and retries.
        *down.lock().unwrap() = true;
        std::thread::sleep(Duration::from_millis(3000));
        assert!(stats.failing.load(Ordering::Relaxed), "health must see the failing source");
        assert!(stats.reopen_attempts.load(Ordering::Relaxed) >= 3);
        let before = stats.frames_read.load(Ordering::Relaxed);
        // It comes back: frames flow again within 2 s, without restarting anything.
        *down.lock().unwrap() = false;
        let back = Instant::now();
        while stats.frames_read.load(Ordering::Relaxed) == before {
            assert!(back.elapsed() < Duration::from_secs(2), "not resumed within 2 s");
            std::thread::sleep(Duration::from_millis(10));
        }
        assert!(!stats.failing.load(Ordering::Relaxed));
        stop.store(true, Ordering::Relaxed);
        h.join().unwrap();
    }
}

#[cfg(test)]
mod image_folder_tests {
    use super::*;

    #[test]
    fn an_unreadable_image_is_skipped_not_retried_for_ever() {
        let dir = tempfile::tempdir().unwrap();
        let img = cv_core::Mat::new_rows_cols_with_default(8, 8, cv_core::CV_8UC3, cv_core::Scalar::all(90.0)).unwrap();
        for n in ["a.png", "c.png", "d.png"] {
            opencv::imgcodecs::imwrite(dir.path().join(n).as_os_str(), &img, &cv_core::Vector::new()).unwrap();
        }
        std::fs::write(dir.path().join("b.png"), b"not a png").unwrap();
        let src = ImageDirSource::open(dir.path(), 10.0).unwrap();
        let queue = DropOldestQueue::new(8);
        let stats = Arc::new(CaptureStats::default());
        let h = spawn_capture(
            "imgs".into(),
            Box::new(src),
            CaptureOptions {
                realtime: false,
                looping: false,
                max_frames: None,
                lossless: true,
                max_backoff: Duration::from_secs(1),
            },
            queue.clone(),
            FramePool::new(4),
            Arc::new(AtomicBool::new(false)),
            stats.clone(),
        )
        .unwrap();
        h.join().unwrap();
        assert_eq!(stats.frames_read.load(Ordering::Relaxed), 3);
        assert_eq!(stats.read_errors.load(Ordering::Relaxed), 1);
        // Timestamps follow the folder order at 10 fps, the bad image keeping its slot.
        let t: Vec<u64> =
            std::iter::from_fn(|| queue.pop_timeout(Duration::from_millis(10)).ok()).map(|f| f.index).collect();
        assert_eq!(t, vec![0, 1, 2]);
    }
}
