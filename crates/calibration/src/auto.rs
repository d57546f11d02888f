//! Automatic mode, step one: run the camera path (detector and tracker) over the calibration
//! video and keep every track's bottom-centre over video time, for pairing with the GPS log.

use polecam::detect::labels::road_class_named;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use v2x::road_class::RoadClass;

use anyhow::anyhow;
use opencv::prelude::*;

use polecam::capture::{self, FrameSource, FrameTime, OpenCvSource};
use polecam::config::Config;
use polecam::detect::ModelConfig;
use polecam::pipeline::{CameraPath, InputSizing};
use polecam::track::{IdAllocator, TrackerConfig};
use polecam::types::CaptureTime;

/// The test vehicle is a vehicle: pairing never considers other classes.
const VEHICLE_CLASSES: [RoadClass; 6] =
    [RoadClass::Bicycle, RoadClass::Car, RoadClass::Van, RoadClass::Motorcycle, RoadClass::Bus, RoadClass::Truck];

/// The detector and tracker settings for the calibration drive-by.
pub struct TrackingSettings {
    pub model_path: PathBuf,
    pub model: ModelConfig,
    pub tracker: TrackerConfig,
    pub library: Option<PathBuf>,
}

impl TrackingSettings {
    /// The site config's `[model]` / `[tracker]` (or their defaults), on the CPU, restricted to
    /// the vehicle classes it detects; `model` overrides the model file.
    pub fn from_site(site: Option<&Config>, model: Option<PathBuf>) -> Self {
        let mut m = site.map_or_else(ModelConfig::default, |c| c.model.clone());
        m.execution_providers = vec!["cpu".into()];
        m.classes.retain(|c| road_class_named(c).is_some_and(|r| VEHICLE_CLASSES.contains(&r)));
        Self {
            model_path: model.or_else(|| site.map(Config::model_path)).unwrap_or_else(polecam::assets::default_model),
            model: m,
            tracker: site.map_or_else(TrackerConfig::default, |c| c.tracker.clone()),
            library: site.and_then(Config::onnxruntime_library),
        }
    }
}

/// Each confirmed track's (video time s, u, v) in time order, by track id.
pub type TrackPoints = HashMap<u16, Vec<(f64, f64, f64)>>;

/// id → (video time s, u, v) of each confirmed track, in time order.
pub fn track_video(video: &Path, s: &TrackingSettings) -> anyhow::Result<TrackPoints> {
    let mut path = CameraPath::new(
        "calibration",
        &s.model_path,
        &s.model,
        s.library.as_deref(),
        &s.tracker,
        IdAllocator::shared(),
        None,
        InputSizing::Given(None),
    )?;
    let mut src = OpenCvSource::file(video)?;
    let mut mat = opencv::core::Mat::default();
    let mut out: HashMap<u16, Vec<(f64, f64, f64)>> = HashMap::new();
    let start = CaptureTime::now();
    while let Some(t) = src.read(&mut mat)? {
        let FrameTime::Media(t) = t else { continue };
        let (w, h) = (mat.cols() as u32, mat.rows() as u32);
        let bytes = capture::frame_bytes(&mat).ok_or_else(|| anyhow!("{}: frame is not 8-bit BGR", video.display()))?;
        let captured = CaptureTime::after(&start, t);
        path.process(bytes, w, h, captured).map_err(|e| anyhow!("{}: {e}", video.display()))?;
        for st in path.tracks() {
            let (u, v) = st.bbox.bottom_centre();
            out.entry(st.track_id).or_default().push((t.as_secs_f64(), u as f64, v as f64));
        }
    }
    Ok(out)
}
