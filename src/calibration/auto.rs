//! Automatic mode, step one: run the detector and tracker over the calibration video and keep
//! every track's bottom-centre over video time, for pairing with the GPS log.

use std::collections::HashMap;
use std::path::Path;

use anyhow::anyhow;
use opencv::prelude::*;

use crate::capture::{self, FrameSource, FrameTime, OpenCvSource};
use crate::config::{ModelConfig, TrackerConfig};
use crate::detect::{Decoder, Detector};
use crate::roi::{Preprocessor, Rect};
use crate::track::{IdAllocator, Tracker};
use crate::types::CaptureTime;

/// id → (video time s, u, v) of each confirmed track, in time order. Only vehicle classes.
pub fn track_video(video: &Path, model: &Path, library: Option<&Path>) -> anyhow::Result<HashMap<u16, Vec<(f64, f64, f64)>>> {
    let mut mcfg = ModelConfig::default();
    mcfg.execution_providers = vec!["cpu".into()];
    let mut detector = Detector::load(model, &mcfg, library)?;
    let mut src = OpenCvSource::file(video)?;
    let mut decoder = Decoder::new(0.25, 0.45, &[1, 2, 3, 5, 7]);
    let mut tracker = Tracker::new(TrackerConfig::default(), IdAllocator::shared());
    let mut mat = opencv::core::Mat::default();
    let mut pre: Option<Preprocessor> = None;
    let (mut dets, mut states) = (Vec::new(), Vec::new());
    let mut out: HashMap<u16, Vec<(f64, f64, f64)>> = HashMap::new();
    let start = CaptureTime::now();
    while let Some(t) = src.read(&mut mat)? {
        let FrameTime::Media(t) = t else { continue };
        let (w, h) = (mat.cols() as u32, mat.rows() as u32);
        let bytes = capture::frame_bytes(&mat).ok_or_else(|| anyhow!("{}: frame is not 8-bit BGR", video.display()))?;
        if pre.is_none() {
            let (iw, ih) = detector.fixed_input.unwrap_or(detector.default_input);
            pre = Some(Preprocessor::new(w, h, Rect::full(w, h), &[], iw, ih)?);
        }
        let p = pre.as_mut().expect("set above");
        p.run(bytes)?;
        let lb = p.letterbox;
        detector.infer(p.input(), p.input_shape(), |o, s| decoder.decode(o, s, &lb, &mut dets))??;
        let captured = CaptureTime { mono: start.mono + t, utc: start.utc + t };
        tracker.update(&dets, captured, &mut states);
        for st in &states {
            let (u, v) = st.bbox.bottom_centre();
            out.entry(st.track_id).or_default().push((t.as_secs_f64(), u as f64, v as f64));
        }
    }
    Ok(out)
}
