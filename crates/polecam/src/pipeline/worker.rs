//! A camera's inference thread: frames from its capture queue through the [`CameraPath`] and
//! the [`Projector`] into the object table, the JSON-lines writer, annotated frames and the
//! merge gate; stage times into its [`CameraHandle`].

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::anyhow;
use opencv::prelude::*;

use super::camera_path::{CameraPath, PathError};
use crate::capture::diagnosis::ImageDiagnosis;
use crate::capture::{self, FramePool};
use crate::config::{Camera, Config};
use crate::emit::ObjectTable;
use crate::geometry::Projector;
use crate::merge::MergeGate;
use crate::output::{annotate_and_write, draw_overlay, LabelRect, ObjectsSender};
use crate::privacy::{self, Privacy};
use crate::queue::PopError;
use crate::record::Recorder;
use crate::samples::Stage;
use crate::telemetry::health::CameraHandle;
use crate::telemetry::live::{LiveCamera, LIVE_MAX_WIDTH};
use crate::track::IdAllocator;
use crate::types::{Frame, RoadObject};
use v2x::sync::Locked;

/// Everything a camera worker is handed when it starts.
pub(super) struct WorkerContext {
    pub camera: Camera,
    pub cfg: Arc<Config>,
    pub handle: CameraHandle,
    pub pool: FramePool,
    pub table: Arc<ObjectTable>,
    pub ids: Arc<Mutex<IdAllocator>>,
    pub objects_out: Option<ObjectsSender>,
    pub annotate: Option<PathBuf>,
    pub stop: Arc<AtomicBool>,
    pub merge_gate: Option<Arc<MergeGate>>,
    pub live: Option<Arc<LiveCamera>>,
    /// Held from the tracker update to the object table's landing: the two cameras' workers
    /// take turns there, so the landing order is the id allocator's order too (`record`).
    pub order: Arc<Mutex<()>>,
    pub recorder: Option<Recorder>,
}

struct Worker {
    ctx: WorkerContext,
    path: CameraPath,
    projector: Projector,
    objects: Vec<RoadObject>,
    labels: Vec<LabelRect>,
    live_buffers: LiveBuffers,
    privacy: PrivacyBuffers,
    /// Stream time of the last frame recorded as an image.
    last_image_us: Option<i64>,
    /// Whether this camera can see (frozen, covered, blinded; moved where asked), frame by frame.
    diagnosis: ImageDiagnosis,
}

/// What masking and the recorded image reuse frame after frame.
#[derive(Default)]
struct PrivacyBuffers {
    rects: Vec<opencv::core::Rect>,
    small: opencv::core::Mat,
    jpeg: opencv::core::Vector<u8>,
}

/// Loads the model and runs the camera path until its queue closes or `stop` is set.
pub(super) fn run(ctx: WorkerContext, bar: Option<&indicatif::ProgressBar>) -> anyhow::Result<()> {
    let path = CameraPath::for_camera(&ctx.cfg, &ctx.camera, ctx.ids.clone())?;
    tracing::info!("{} ({})", path.providers().summary(), path.detector().model_path.display());
    tracing::info!("labels from {}: {} classes", path.labels().source, path.labels().len());
    if ctx.cfg.privacy == crate::privacy::Privacy::Mask {
        for gap in path.labels().privacy_gaps() {
            tracing::warn!("privacy: {gap} ([model.labels] / [model.road_classes])");
        }
    }
    *ctx.handle.providers.locked() = Some(path.providers().clone());
    let horizon = ctx.cfg.tracker.max_lost_frames as u64 + 2;
    let projector = Projector::new(
        ctx.handle.id.clone(),
        ctx.camera.calibration.clone(),
        ctx.camera.heading_deg,
        &ctx.cfg.geometry,
        horizon,
    );
    if let Some(w) = projector.calibration().ground_warning() {
        tracing::warn!("{w}");
    }
    tracing::info!(
        "{} ground model, {:?} estimator, objects reported up to {:.0} m",
        projector.ground().name(),
        ctx.cfg.geometry.speed_estimator,
        projector.max_report_range_m()
    );
    let mut diagnosis = ImageDiagnosis::new();
    if ctx.camera.check_moved {
        diagnosis = diagnosis.with_alignment(ctx.camera.hfov_deg);
    }
    let mut w = Worker {
        ctx,
        path,
        projector,
        objects: Vec::with_capacity(64),
        labels: Vec::with_capacity(64),
        live_buffers: LiveBuffers::default(),
        privacy: PrivacyBuffers::default(),
        last_image_us: None,
        diagnosis,
    };
    loop {
        let frame = match w.ctx.handle.queue.pop_timeout(Duration::from_millis(100)) {
            // Stopped: what is still queued is dropped (counted), not processed after the stop.
            Ok(f) if w.ctx.stop.load(Ordering::Relaxed) => {
                w.ctx.handle.frames_dropped_at_stop.fetch_add(1, Ordering::Relaxed);
                w.ctx.pool.give_back(f.image);
                continue;
            }
            Ok(f) => f,
            Err(PopError::Timeout) if w.ctx.stop.load(Ordering::Relaxed) => break,
            Err(PopError::Timeout) => continue,
            Err(PopError::Closed) => break,
        };
        let image = w.frame(frame)?;
        w.ctx.pool.give_back(image);
        if let Some(b) = bar {
            b.inc(1);
        }
    }
    Ok(())
}

impl Worker {
    /// One frame through the path; hands its buffer back. A bad frame is skipped with a warning.
    fn frame(&mut self, mut frame: Frame) -> anyhow::Result<opencv::core::Mat> {
        let t_start = Instant::now();
        let name = &self.ctx.camera.name;
        let (w, h) = (frame.image.cols() as u32, frame.image.rows() as u32);
        let Some(bytes) = capture::frame_bytes(&frame.image) else {
            tracing::warn!("frame {} is not continuous 8-bit BGR; skipped", frame.index);
            return Ok(frame.image);
        };
        let t_diagnosis = Instant::now();
        let diagnosis = self.diagnosis.observe_image(&frame.image, frame.captured);
        let diagnosis_ms = t_diagnosis.elapsed().as_secs_f64() * 1e3;
        let (image_fault, changed) = match diagnosis {
            Ok(r) => r,
            Err(e) => {
                tracing::warn!("frame {}: the image diagnosis failed: {e}", frame.index);
                (self.diagnosis.fault(), false)
            }
        };
        if changed {
            self.ctx.handle.set_image_fault(image_fault);
            match image_fault {
                Some(f) if !f.blinds() => {
                    let seen = self.diagnosis.seen();
                    tracing::warn!(
                        "camera '{name}': {} at frame {} ({:?}): the CPMs claim only the {:.0} % of its width it still sees ({:?})",
                        f.name(),
                        frame.index,
                        self.diagnosis.last,
                        seen.map_or(0.0, |s| (s.to - s.from) * 100.0),
                        seen
                    )
                }
                Some(f) => tracing::warn!(
                    "camera '{name}': {} at frame {} ({:?}; turn against the reference: {:?}): its region is withdrawn from the CPMs",
                    f.name(),
                    frame.index,
                    self.diagnosis.last,
                    self.diagnosis.alignment.as_ref().and_then(|a| a.last)
                ),
                None => tracing::info!(
                    "camera '{name}': sees again at frame {}: its region is back in the CPMs",
                    frame.index
                ),
            }
        }
        let mut times = match self.path.detect(bytes, w, h) {
            Ok(t) => t,
            Err(PathError::Frame(e)) => {
                tracing::warn!("frame {}: {e}", frame.index);
                return Ok(frame.image);
            }
            Err(PathError::Fatal(e)) => return Err(anyhow!(e)),
        };
        let handle = &self.ctx.handle;
        *handle.input_size.locked() = self.path.input_size();
        let t_project;
        {
            let _turn = self.ctx.order.locked();
            times.track_ms = self.path.track(frame.captured);
            t_project = Instant::now();
            self.projector.project(frame.index, frame.captured, self.path.tracks(), &mut self.objects);
            let sensor_id = self.ctx.camera.sensor_id;
            let landing = self.ctx.table.update_frame(sensor_id, self.diagnosis.seen(), frame.captured, &self.objects);
            if let Some(r) = &self.ctx.recorder {
                let t = Instant::now();
                r.frame(
                    name,
                    frame.index,
                    landing,
                    frame.captured,
                    (w, h),
                    self.path.detections(),
                    &self.objects,
                    image_fault,
                    self.diagnosis.seen(),
                );
                r.worker_time(t.elapsed());
            }
        }
        if let Some(g) = &self.ctx.merge_gate {
            g.observe(&self.objects);
        }
        let t_end = Instant::now();
        handle.tracks_alive.store(self.path.tracks_alive(), Ordering::Relaxed);
        if let Some(out) = &self.ctx.objects_out {
            out.send(&self.objects)?;
        }
        let live = self.ctx.live.as_ref().filter(|l| l.wants_frame(t_end));
        let record_image = self.ctx.recorder.as_ref().filter(|r| {
            r.config.image_hz > 0.0
                && self
                    .last_image_us
                    .is_none_or(|last| (frame.captured.stream_us - last) as f64 >= 1e6 / r.config.image_hz)
        });
        // Pixels leave the process below: people and plates are masked first (privacy.rs).
        let t_mask = Instant::now();
        if (live.is_some() || record_image.is_some() || self.ctx.annotate.is_some())
            && self.ctx.cfg.privacy == Privacy::Mask
        {
            let p = &mut self.privacy;
            let r = self.ctx.camera.roi.rect();
            let road = opencv::core::Rect::new(r.x as i32, r.y as i32, r.width as i32, r.height as i32);
            if let Err(e) = privacy::mask(&mut frame.image, self.path.mask_detections(), Some(road), &mut p.rects) {
                // Never an unmasked image: without the mask this frame's pixels stay in.
                tracing::warn!("frame {}: masking failed ({e}); its image is not shown or recorded", frame.index);
                return Ok(frame.image);
            }
        }
        if let Some(r) = record_image {
            self.last_image_us = Some(frame.captured.stream_us);
            match self.privacy.encode(
                &frame.image,
                r.config.image_max_width,
                r.config.jpeg_quality,
                r.config.image_format,
            ) {
                Ok(jpeg) => r.image(&handle.id.name, frame.captured, jpeg),
                Err(e) => tracing::warn!("recorded frame {}: {e}", frame.index),
            }
            // The mask is the recording's cost where nothing else wanted pixels of this frame.
            r.worker_time(t_mask.elapsed());
        }
        if let Some(live) = live {
            if let Err(e) = self.live_buffers.render(
                &frame.image,
                frame.index,
                &self.ctx.camera.roi,
                self.projector.calibration(),
                &self.objects,
                &mut self.labels,
                live,
            ) {
                tracing::warn!("live view frame {}: {e}", frame.index);
            }
        }
        if let Some(dir) = &self.ctx.annotate {
            if let Err(e) = annotate_and_write(
                &mut frame.image,
                dir,
                name,
                frame.index,
                &self.ctx.camera.roi,
                self.projector.calibration(),
                &self.objects,
                &mut self.labels,
            ) {
                tracing::warn!("annotate frame {}: {e}", frame.index);
            }
        }
        let ms = |a: Instant, b: Instant| b.saturating_duration_since(a).as_secs_f64() * 1e3;
        let mut st = handle.times.locked();
        st.frames += 1;
        st.first_start.get_or_insert(t_start);
        st.last_end = Some(t_end);
        st.record(Stage::Capture, ms(frame.captured.mono, t_start));
        st.record(Stage::Roi, times.roi_ms);
        st.record(Stage::Inference, times.inference_ms);
        st.record(Stage::Decode, times.decode_ms);
        st.record(Stage::Track, times.track_ms);
        st.record(Stage::Project, ms(t_project, t_end));
        st.record(Stage::Diagnosis, diagnosis_ms);
        Ok(frame.image)
    }
}

impl PrivacyBuffers {
    /// The (masked) frame as the recording keeps it: at most `max_width` wide, JPEG or PNG.
    fn encode(
        &mut self,
        image: &opencv::core::Mat,
        max_width: u32,
        quality: i32,
        format: crate::record::ImageFormat,
    ) -> opencv::Result<Vec<u8>> {
        use opencv::{imgcodecs, imgproc};
        let src = if image.cols() > max_width as i32 {
            let scale = max_width as f64 / image.cols() as f64;
            imgproc::resize(image, &mut self.small, opencv::core::Size::new(0, 0), scale, scale, imgproc::INTER_AREA)?;
            &self.small
        } else {
            image
        };
        let params: opencv::core::Vector<i32> = match format {
            crate::record::ImageFormat::Jpeg => [imgcodecs::IMWRITE_JPEG_QUALITY, quality].into_iter().collect(),
            crate::record::ImageFormat::Png => [imgcodecs::IMWRITE_PNG_COMPRESSION, 1].into_iter().collect(),
        };
        imgcodecs::imencode(format.extension(), src, &mut self.jpeg, &params)?;
        Ok(self.jpeg.to_vec())
    }
}

/// Buffers of the live view, reused frame after frame: the overlay copy, its downscaled
/// version, the JPEG.
#[derive(Default)]
struct LiveBuffers {
    overlay: opencv::core::Mat,
    small: opencv::core::Mat,
    jpeg: opencv::core::Vector<u8>,
}

impl LiveBuffers {
    /// Renders a frame's overlay into the live view (downscaled, JPEG).
    #[allow(clippy::too_many_arguments)]
    fn render(
        &mut self,
        image: &opencv::core::Mat,
        index: u64,
        roi: &crate::roi::RoiConfig,
        calibration: &crate::geometry::Calibration,
        objects: &[RoadObject],
        labels: &mut Vec<LabelRect>,
        live: &LiveCamera,
    ) -> opencv::Result<()> {
        use opencv::{imgcodecs, imgproc};
        let t0 = Instant::now();
        image.copy_to(&mut self.overlay)?;
        draw_overlay(&mut self.overlay, roi, calibration, objects, labels)?;
        let src = if self.overlay.cols() > LIVE_MAX_WIDTH {
            let scale = LIVE_MAX_WIDTH as f64 / self.overlay.cols() as f64;
            imgproc::resize(
                &self.overlay,
                &mut self.small,
                opencv::core::Size::new(0, 0),
                scale,
                scale,
                imgproc::INTER_AREA,
            )?;
            &self.small
        } else {
            &self.overlay
        };
        let params: opencv::core::Vector<i32> = [imgcodecs::IMWRITE_JPEG_QUALITY, 70].into_iter().collect();
        imgcodecs::imencode(".jpg", src, &mut self.jpeg, &params)?;
        live.publish(self.jpeg.to_vec(), index, t0.elapsed().as_secs_f64() * 1e3);
        Ok(())
    }
}
