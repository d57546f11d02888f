//! One camera's chain from frame to tracks — preprocess (ROI, letterbox) → infer (ONNX
//! Runtime) → decode (+ NMS) → track — built from the config's sections, in one place for every
//! caller: the pipeline's camera workers, `polecam bench`, `polecam detect` (without the
//! tracker) and the calibration wizard's automatic mode.

use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use crate::config::{Camera, Config};
use crate::detect::{Decoder, DetectError, Detector, Labels, ModelConfig, ProviderChoice};
use crate::roi::{auto_far_field, FarField, Letterbox, Preprocessor, Rect, RoiConfig, STRIDE};
use crate::track::{IdAllocator, Tracker, TrackerConfig};
use crate::types::{CaptureTime, Detection, TrackState};

/// How the model input size is chosen for models with dynamic H/W (fixed models keep theirs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum InputSizing {
    /// As `[model]` says: the ROI scaled to fit `max_input_*` (`roi_shaped_input`), or the ROI
    /// letterboxed into a `max_input_width` square.
    Config,
    /// This size, or the model's training size when `None` (square letterbox).
    Given(Option<(u32, u32)>),
}

/// Milliseconds spent per stage on one frame.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PathTimes {
    pub roi_ms: f64,
    pub inference_ms: f64,
    pub decode_ms: f64,
    pub track_ms: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum PathError {
    /// This frame failed (e.g. an inference error); the next one may not.
    #[error("{0}")]
    Frame(String),
    /// The path cannot go on (bad ROI for the frame size, a model whose output cannot be read).
    #[error("{0}")]
    Fatal(String),
}

pub struct CameraPath {
    name: String,
    detector: Detector,
    /// The model's labels and their road classes (`[model.labels]`, else its metadata).
    labels: Labels,
    decoder: Decoder,
    tracker: Tracker,
    /// None = the whole frame.
    roi: Option<RoiConfig>,
    far_field: FarField,
    /// The reference line's far end in frame pixels (for `far_field = "auto"` without a ground
    /// plane).
    far_end_px: Option<(f64, f64)>,
    /// What `far_field = "auto"` plans the tiles from: the calibration, its ground model and
    /// the reporting range.
    far_site: Option<(Arc<crate::geometry::Calibration>, crate::geometry::GroundModel, f64)>,
    sizing: InputSizing,
    model: ModelConfig,
    /// The preprocessor for the current frame size.
    pre: Option<(u32, u32, Preprocessor)>,
    detections: Vec<Detection>,
    /// The privacy mask's decode (its own threshold and NMS) and its detections, when on.
    mask_decoder: Option<Decoder>,
    mask_detections: Vec<Detection>,
    tracks: Vec<TrackState>,
}

fn ms(a: Instant, b: Instant) -> f64 {
    b.saturating_duration_since(a).as_secs_f64() * 1e3
}

impl CameraPath {
    /// A path with explicit parts (tools); `library` is the ONNX Runtime library (else
    /// ORT_DYLIB_PATH).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        name: &str,
        model_path: &Path,
        model: &ModelConfig,
        library: Option<&Path>,
        tracker: &TrackerConfig,
        ids: Arc<Mutex<IdAllocator>>,
        roi: Option<RoiConfig>,
        sizing: InputSizing,
    ) -> Result<Self, DetectError> {
        let detector = Detector::load(model_path, model, library)?;
        let merr = |why: String| DetectError::Model { path: model_path.to_owned(), why };
        let labels = Labels::for_model(model, detector.metadata_names.as_deref()).map_err(merr)?;
        if let Some(n) = detector.num_classes.filter(|&n| n != labels.len()) {
            return Err(merr(format!(
                "the model has {n} classes and its labels ({}) {}: give [model.labels] one label per class",
                labels.source,
                labels.len()
            )));
        }
        Ok(Self {
            name: name.to_string(),
            // An empty `classes` keeps every class the model has (`polecam detect`).
            decoder: Decoder::new(
                model.confidence,
                model.nms_iou,
                &labels,
                Some(&model.road_class_filter()[..]).filter(|_| !model.classes.is_empty()),
            ),
            labels,
            detector,
            tracker: Tracker::new(tracker.clone(), ids),
            roi,
            far_field: FarField::Off,
            far_end_px: None,
            far_site: None,
            sizing,
            model: model.clone(),
            pre: None,
            detections: Vec::with_capacity(128),
            mask_decoder: None,
            mask_detections: Vec::with_capacity(128),
            tracks: Vec::with_capacity(64),
        })
    }

    /// The path of a configured camera, as the pipeline runs it.
    pub fn for_camera(cfg: &Config, cam: &Camera, ids: Arc<Mutex<IdAllocator>>) -> anyhow::Result<Self> {
        let library = cfg.onnxruntime_library();
        let path = Self::new(
            &cam.name,
            &cfg.model_path(),
            &cfg.model,
            library.as_deref(),
            &cfg.tracker,
            ids,
            Some(cam.roi.clone()),
            InputSizing::Config,
        )
        .map_err(|e| anyhow::anyhow!("camera '{}': {e}", cam.name))?;
        let cal = &cam.calibration;
        let far_s = cal.distance.s_max.min(cal.line.length());
        let mut path = path.with_far_field(cam.far_field.clone(), Some(cal.line.point_at(far_s)));
        let ground =
            cal.ground_model(cam.heading_deg, cfg.geometry.ground_model == crate::geometry::GroundModelChoice::Line);
        path.far_site = Some((cal.clone(), ground, crate::geometry::project::report_range_m(cal, &cfg.geometry)));
        if cfg.privacy == crate::privacy::Privacy::Mask {
            path.mask_decoder = Some(Decoder::new(
                cfg.model.mask_confidence,
                cfg.model.nms_iou,
                &path.labels,
                Some(&crate::privacy::MASKED_CLASSES),
            ));
        }
        Ok(path)
    }

    /// The detections the privacy mask covers: its own lower threshold where it has one,
    /// else the tracker's.
    pub fn mask_detections(&self) -> &[Detection] {
        if self.mask_decoder.is_some() {
            &self.mask_detections
        } else {
            &self.detections
        }
    }

    /// Adds the far-field crop (`auto` is placed around `far_end_px`, the reference line's far
    /// end); takes effect from the next frame size change (the first frame).
    pub fn with_far_field(mut self, far_field: FarField, far_end_px: Option<(f64, f64)>) -> Self {
        self.far_field = far_field;
        self.far_end_px = far_end_px;
        self.pre = None;
        self
    }

    /// The far-field rectangles for a `w`×`h` frame whose near field is letterboxed as `near`:
    /// `auto` plans them from the ground model (every calibrated lane, from where the near field
    /// loses a car out to the reporting range, within `model.far_field_budget_px`; see
    /// [`crate::geometry::far_field`]); a calibration without a ground plane gets the one tile
    /// around the reference line's far end.
    fn far_rects(&self, near: &Letterbox, w: u32, h: u32) -> Vec<Rect> {
        match (&self.far_field, self.far_end_px) {
            (FarField::Off, _) => Vec::new(),
            (FarField::Rect(r), _) => vec![*r],
            (FarField::Auto, _) if near.gain >= 0.99 => {
                tracing::info!("far_field = \"auto\" is off: the near field is not downscaled (gain {:.2})", near.gain);
                Vec::new()
            }
            (FarField::Auto, end) => {
                let m = &self.model;
                let planned =
                    self.far_site.as_ref().filter(|(cal, ..)| (cal.image_width, cal.image_height) == (w, h)).and_then(
                        |(cal, ground, to_m)| {
                            crate::geometry::far_field::for_camera(
                                cal,
                                ground,
                                near,
                                *to_m,
                                m.far_field_budget_px,
                                m.far_field_min_object_px,
                            )
                        },
                    );
                match (planned, end) {
                    (Some(p), _) => {
                        tracing::info!(
                            "far field for the road {:.1}..{:.1} m across, {:.0}..{:.0} m along: {} tile(s), {} input px (budget {})",
                            p.lateral_m.0, p.lateral_m.1, p.from_m, p.to_m, p.tiles.len(), p.cost_px, m.far_field_budget_px
                        );
                        p.tiles
                    }
                    (None, Some(end)) => {
                        // Half the near input's width, a quarter of it high: at a 640 input, 320x160.
                        let up = |v: u32| v.div_ceil(STRIDE) * STRIDE;
                        let (fw, fh) = (up(m.max_input_width / 2), up(m.max_input_width / 4));
                        vec![auto_far_field(end, w, h, fw, fh)]
                    }
                    (None, None) => Vec::new(),
                }
            }
        }
    }

    /// The model's labels and the road classes they map to.
    pub fn labels(&self) -> &Labels {
        &self.labels
    }

    pub fn detector(&self) -> &Detector {
        &self.detector
    }

    pub fn providers(&self) -> &ProviderChoice {
        &self.detector.providers
    }

    /// The model input (width, height), once the first frame has fixed it.
    pub fn input_size(&self) -> Option<(u32, u32)> {
        self.pre.as_ref().map(|(_, _, p)| (p.layout.width, p.layout.height))
    }

    /// The current frame's detections (frame pixels, highest confidence first).
    pub fn detections(&self) -> &[Detection] {
        &self.detections
    }

    /// The confirmed tracks after the current frame.
    pub fn tracks(&self) -> &[TrackState] {
        &self.tracks
    }

    /// Tracks the tracker holds (confirmed or not).
    pub fn tracks_alive(&self) -> usize {
        self.tracker.len()
    }

    fn input_size_for(&self, frame_w: u32, frame_h: u32) -> (u32, u32) {
        let fixed = self.detector.fixed_input;
        let m = &self.model;
        match self.sizing {
            InputSizing::Config => {
                let (rw, rh) = self.roi.as_ref().map_or((frame_w, frame_h), |r| (r.width, r.height));
                m.near_input_size(rw, rh, fixed)
            }
            InputSizing::Given(size) => fixed.or(size).unwrap_or(self.detector.default_input),
        }
    }

    /// Makes the preprocessor for this frame size (on the first frame and when the size changes).
    fn ensure_preprocessor(&mut self, w: u32, h: u32) -> Result<(), PathError> {
        if self.pre.as_ref().is_some_and(|(pw, ph, _)| (*pw, *ph) == (w, h)) {
            return Ok(());
        }
        let (iw, ih) = self.input_size_for(w, h);
        let (rect, polygon) = match &self.roi {
            Some(r) => (r.rect(), r.polygon.as_slice()),
            None => (Rect::full(w, h), &[][..]),
        };
        let far = self.far_rects(&Letterbox::new(rect, iw, ih), w, h);
        let p = Preprocessor::with_far_field(w, h, rect, polygon, iw, ih, &far)
            .map_err(|e| PathError::Fatal(format!("camera '{}': camera[].roi / far_field: {e}", self.name)))?;
        match far.is_empty() {
            false => tracing::info!(
                "{w}x{h} frames, ROI {}x{}+{}+{} → {iw}x{ih}, far field {} at native resolution below it → model input {}x{}",
                rect.width, rect.height, rect.x, rect.y,
                far.iter().map(|f| format!("{}x{}+{}+{}", f.width, f.height, f.x, f.y)).collect::<Vec<_>>().join(", "),
                p.layout.width, p.layout.height
            ),
            true => tracing::info!("{w}x{h} frames, ROI {}x{}+{}+{} → model input {iw}x{ih}", rect.width, rect.height, rect.x, rect.y),
        }
        self.pre = Some((w, h, p));
        Ok(())
    }

    /// Preprocess → infer → decode a continuous BGR frame of `w`×`h`; see [`Self::detections`].
    pub fn detect(&mut self, bgr: &[u8], w: u32, h: u32) -> Result<PathTimes, PathError> {
        let t0 = Instant::now();
        self.ensure_preprocessor(w, h)?;
        let Some((_, _, p)) = self.pre.as_mut() else {
            return Err(PathError::Fatal(format!("camera '{}': no preprocessor", self.name)));
        };
        p.run(bgr).map_err(|e| PathError::Fatal(format!("camera '{}': {e}", self.name)))?;
        let t_roi = Instant::now();
        let layout = p.layout;
        let (decoder, detections) = (&mut self.decoder, &mut self.detections);
        let (mask_decoder, mask_detections) = (&mut self.mask_decoder, &mut self.mask_detections);
        let mut decode_ms = 0.0;
        let result = self.detector.infer(p.input(), p.input_shape(), |out, out_shape| {
            let t = Instant::now();
            let r = decoder.decode_layout(out, out_shape, &layout, detections);
            if let (Ok(()), Some(m)) = (&r, mask_decoder.as_mut()) {
                // Same output, the mask's threshold: the same shape was just accepted.
                let _ = m.decode_layout(out, out_shape, &layout, mask_detections);
            }
            decode_ms = ms(t, Instant::now());
            r
        });
        match result {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                return Err(PathError::Fatal(format!(
                    "camera '{}': model {}: {e}",
                    self.name,
                    self.detector.model_path.display()
                )))
            }
            Err(e) => return Err(PathError::Frame(e.to_string())),
        }
        let t_infer = Instant::now();
        Ok(PathTimes { roi_ms: ms(t0, t_roi), inference_ms: ms(t_roi, t_infer) - decode_ms, decode_ms, track_ms: 0.0 })
    }

    /// The model input this path feeds for a `w`×`h` frame (near field and far tiles, exactly
    /// as [`Self::detect`] would): the tensor and its NCHW shape. For tools that calibrate or
    /// time a model on the product's own inputs.
    pub fn preprocess(&mut self, bgr: &[u8], w: u32, h: u32) -> Result<(&[f32], [usize; 4]), PathError> {
        self.ensure_preprocessor(w, h)?;
        let Some((_, _, p)) = self.pre.as_mut() else {
            return Err(PathError::Fatal(format!("camera '{}': no preprocessor", self.name)));
        };
        p.run(bgr).map_err(|e| PathError::Fatal(format!("camera '{}': {e}", self.name)))?;
        Ok((p.input(), p.input_shape()))
    }

    /// [`Self::detect`], then the tracker update for a frame captured at `captured`; see
    /// [`Self::tracks`].
    pub fn process(&mut self, bgr: &[u8], w: u32, h: u32, captured: CaptureTime) -> Result<PathTimes, PathError> {
        let mut times = self.detect(bgr, w, h)?;
        times.track_ms = self.track(captured);
        Ok(times)
    }

    /// Puts recorded detections in place of a detect (a replay's frame without its image).
    pub fn set_detections(&mut self, detections: &[Detection]) {
        self.detections.clear();
        self.detections.extend_from_slice(detections);
    }

    /// The tracker update on the current detections (after [`Self::detect`]); returns its ms.
    /// The pipeline calls it in landing order (see `record`): the id allocator is shared.
    pub fn track(&mut self, captured: CaptureTime) -> f64 {
        let t = Instant::now();
        self.tracker.update(&self.detections, captured, &mut self.tracks);
        ms(t, Instant::now())
    }
}
