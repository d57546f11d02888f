//! OpenCV-backed sources: video files (FFmpeg), V4L2 devices, GStreamer pipelines, and image
//! folders (imgcodecs).

use std::path::{Path, PathBuf};
use std::time::Duration;

use opencv::core as cv_core;
use opencv::prelude::*;
use opencv::{imgcodecs, videoio};

use super::{CaptureError, FrameSource, FrameTime};

enum Kind {
    File(PathBuf),
    V4l2 { device: String, width: u32, height: u32, fps: f64, fourcc: String },
    Gstreamer(String),
}

pub struct OpenCvSource {
    kind: Kind,
    cap: videoio::VideoCapture,
    fps: Option<f64>,
    frames_in_file: Option<u64>,
    read_in_file: u64,
    last_pts: Option<Duration>,
}

fn cv_err(source_name: &str, e: opencv::Error) -> CaptureError {
    CaptureError::Open { source_name: source_name.to_owned(), why: e.to_string() }
}

impl OpenCvSource {
    pub fn file(path: &Path) -> Result<Self, CaptureError> {
        let mut s = Self::unopened(Kind::File(path.to_owned()));
        s.reopen()?;
        Ok(s)
    }

    pub fn v4l2(device: &str, width: u32, height: u32, fps: f64, fourcc: &str) -> Result<Self, CaptureError> {
        let mut s =
            Self::unopened(Kind::V4l2 { device: device.to_owned(), width, height, fps, fourcc: fourcc.to_owned() });
        s.reopen()?;
        Ok(s)
    }

    pub fn gstreamer(pipeline: &str) -> Result<Self, CaptureError> {
        let mut s = Self::unopened(Kind::Gstreamer(pipeline.to_owned()));
        s.reopen()?;
        Ok(s)
    }

    fn unopened(kind: Kind) -> Self {
        Self {
            kind,
            cap: videoio::VideoCapture::default().expect("an empty VideoCapture"),
            fps: None,
            frames_in_file: None,
            read_in_file: 0,
            last_pts: None,
        }
    }
}

impl FrameSource for OpenCvSource {
    fn read(&mut self, mat: &mut cv_core::Mat) -> Result<Option<FrameTime>, CaptureError> {
        let name = self.describe();
        if !self.cap.is_opened().unwrap_or(false) {
            return Err(CaptureError::Read { source_name: name, why: "not open".into() });
        }
        let ok =
            self.cap.read(mat).map_err(|e| CaptureError::Read { source_name: name.clone(), why: e.to_string() })?;
        if !ok || mat.empty() {
            return Ok(None);
        }
        if mat.typ() != cv_core::CV_8UC3 {
            return Err(CaptureError::Read {
                source_name: name,
                why: format!("frame type {} is not 8-bit BGR", mat.typ()),
            });
        }
        self.read_in_file += 1;
        match &self.kind {
            Kind::File(_) => {
                // Presentation time of the frame just decoded; fall back to index / fps when
                // the container gives none or it does not advance.
                let by_index = Duration::from_secs_f64((self.read_in_file - 1) as f64 / self.fps.unwrap_or(25.0));
                let pos = self.cap.get(videoio::CAP_PROP_POS_MSEC).unwrap_or(-1.0);
                let pts = if pos.is_finite() && pos >= 0.0 { Duration::from_secs_f64(pos / 1e3) } else { by_index };
                let pts = match self.last_pts {
                    Some(last) if pts <= last => by_index.max(last + Duration::from_millis(1)),
                    _ => pts,
                };
                self.last_pts = Some(pts);
                Ok(Some(FrameTime::Media(pts)))
            }
            _ => Ok(Some(FrameTime::Live)),
        }
    }

    fn reopen(&mut self) -> Result<(), CaptureError> {
        let name = self.describe();
        let _ = self.cap.release();
        self.read_in_file = 0;
        self.last_pts = None;
        let opened = match &self.kind {
            Kind::File(p) => self.cap.open_file(p.as_os_str(), videoio::CAP_FFMPEG),
            Kind::Gstreamer(pipeline) => self.cap.open_file(pipeline, videoio::CAP_GSTREAMER),
            Kind::V4l2 { device, width, height, fps, fourcc } => {
                let r = self.cap.open_file(device, videoio::CAP_V4L2);
                if matches!(r, Ok(true)) {
                    let c: Vec<char> = fourcc.chars().collect();
                    let code = videoio::VideoWriter::fourcc(c[0], c[1], c[2], c[3]).map_err(|e| cv_err(&name, e))?;
                    for (prop, v) in [
                        (videoio::CAP_PROP_FOURCC, code as f64),
                        (videoio::CAP_PROP_FRAME_WIDTH, *width as f64),
                        (videoio::CAP_PROP_FRAME_HEIGHT, *height as f64),
                        (videoio::CAP_PROP_FPS, *fps),
                    ] {
                        let _ = self.cap.set(prop, v);
                    }
                }
                r
            }
        };
        match opened {
            Ok(true) => {}
            Ok(false) => return Err(CaptureError::Open { source_name: name, why: "OpenCV could not open it".into() }),
            Err(e) => return Err(cv_err(&name, e)),
        }
        let fps = self.cap.get(videoio::CAP_PROP_FPS).unwrap_or(0.0);
        self.fps = (fps.is_finite() && fps > 0.0).then_some(fps);
        let n = self.cap.get(videoio::CAP_PROP_FRAME_COUNT).unwrap_or(0.0);
        self.frames_in_file = (matches!(self.kind, Kind::File(_)) && n > 0.0).then_some(n as u64);
        Ok(())
    }

    fn nominal_fps(&self) -> Option<f64> {
        self.fps
    }

    fn frame_count(&self) -> Option<u64> {
        self.frames_in_file
    }

    fn describe(&self) -> String {
        match &self.kind {
            Kind::File(p) => format!("file {}", p.display()),
            Kind::V4l2 { device, .. } => format!("V4L2 device {device}"),
            Kind::Gstreamer(p) => format!("GStreamer pipeline '{p}'"),
        }
    }

    fn is_live(&self) -> bool {
        !matches!(self.kind, Kind::File(_))
    }
}

/// A sorted folder of images (png, jpg, jpeg, bmp), stamped at a configured frame rate.
pub struct ImageDirSource {
    dir: PathBuf,
    files: Vec<PathBuf>,
    next: usize,
    fps: f64,
}

impl ImageDirSource {
    pub fn open(dir: &Path, fps: f64) -> Result<Self, CaptureError> {
        let mut s = Self { dir: dir.to_owned(), files: Vec::new(), next: 0, fps };
        s.reopen()?;
        Ok(s)
    }
}

impl FrameSource for ImageDirSource {
    fn read(&mut self, mat: &mut cv_core::Mat) -> Result<Option<FrameTime>, CaptureError> {
        let Some(path) = self.files.get(self.next) else { return Ok(None) };
        let name = format!("image {}", path.display());
        let index = self.next;
        // Advance first: an unreadable image is skipped, not retried for ever.
        self.next += 1;
        let img = imgcodecs::imread(path.as_os_str(), imgcodecs::IMREAD_COLOR)
            .map_err(|e| CaptureError::Read { source_name: name.clone(), why: e.to_string() })?;
        if img.empty() {
            return Err(CaptureError::Read { source_name: name, why: "not a readable image".into() });
        }
        *mat = img;
        Ok(Some(FrameTime::Media(Duration::from_secs_f64(index as f64 / self.fps))))
    }

    fn reopen(&mut self) -> Result<(), CaptureError> {
        let rd = std::fs::read_dir(&self.dir).map_err(|e| CaptureError::Open {
            source_name: format!("image folder {}", self.dir.display()),
            why: e.to_string(),
        })?;
        let mut files: Vec<PathBuf> = rd
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.extension()
                    .and_then(|e| e.to_str())
                    .is_some_and(|e| ["png", "jpg", "jpeg", "bmp"].contains(&e.to_ascii_lowercase().as_str()))
            })
            .collect();
        files.sort();
        if files.is_empty() {
            return Err(CaptureError::Open {
                source_name: format!("image folder {}", self.dir.display()),
                why: "holds no png/jpg/bmp images".into(),
            });
        }
        self.files = files;
        self.next = 0;
        Ok(())
    }

    fn nominal_fps(&self) -> Option<f64> {
        Some(self.fps)
    }

    fn frame_count(&self) -> Option<u64> {
        Some(self.files.len() as u64)
    }

    fn describe(&self) -> String {
        format!("image folder {}", self.dir.display())
    }

    fn is_live(&self) -> bool {
        false
    }
}
