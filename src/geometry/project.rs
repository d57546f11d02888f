//! The project stage: each confirmed track of a frame becomes a [`RoadObject`] — the box's
//! bottom-centre projected onto the reference line, its distance from the calibration, and a
//! speed from the track's own [`SpeedEstimator`], which this stage keeps between frames.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::{motion_flags, Calibration, GeometryConfig, SpeedEstimator};
use crate::types::{class_name, CameraId, CaptureTime, RoadObject, TrackState};

/// Per-camera projection with the per-track estimator state.
pub struct Projector {
    camera: CameraId,
    calibration: Arc<Calibration>,
    moving_threshold_mps: f64,
    min_interval_s: f64,
    /// Frames after its last observation when a track's estimator is forgotten (the tracker
    /// cannot bring the track back later than this).
    forget_after_frames: u64,
    /// Track id → (estimator, frame index of the last observation).
    speeds: HashMap<u16, (SpeedEstimator, u64)>,
}

impl Projector {
    pub fn new(camera: CameraId, calibration: Arc<Calibration>, cfg: &GeometryConfig, forget_after_frames: u64) -> Self {
        Self {
            camera,
            calibration,
            moving_threshold_mps: cfg.moving_threshold_mps,
            min_interval_s: cfg.speed_sample_interval_ms as f64 / 1000.0,
            forget_after_frames,
            speeds: HashMap::with_capacity(64),
        }
    }

    pub fn calibration(&self) -> &Calibration {
        &self.calibration
    }

    /// Projects this frame's tracks into `out` (cleared first).
    pub fn project(&mut self, frame: u64, captured: CaptureTime, tracks: &[TrackState], out: &mut Vec<RoadObject>) {
        out.clear();
        let t_s = captured.mono.saturating_duration_since(*CLOCK_ORIGIN).as_secs_f64();
        for st in tracks {
            let (u, v) = st.bbox.bottom_centre();
            let (s, distance_m, extrapolated) = self.calibration.distance_at_pixel(u as f64, v as f64);
            let min_interval_s = self.min_interval_s;
            let entry = self.speeds.entry(st.track_id).or_insert_with(|| (SpeedEstimator::new(min_interval_s), frame));
            entry.1 = frame;
            let speed_mps = entry.0.observe(t_s, distance_m);
            let (moving, approaching) = motion_flags(speed_mps, self.moving_threshold_mps);
            out.push(RoadObject {
                camera: self.camera.clone(),
                track_id: st.track_id,
                class_id: st.class_id,
                class_name: class_name(st.class_id),
                confidence: st.confidence,
                bbox: st.bbox,
                s,
                distance_m,
                speed_mps,
                moving,
                approaching,
                extrapolated,
                frame,
                captured,
                first_seen: st.first_seen,
            });
        }
        // Forget speed histories of tracks that cannot come back.
        if frame % 64 == 0 {
            let horizon = self.forget_after_frames;
            self.speeds.retain(|_, (_, last)| frame.saturating_sub(*last) <= horizon);
        }
    }

    /// Tracks whose estimator state is held.
    pub fn len(&self) -> usize {
        self.speeds.len()
    }

    pub fn is_empty(&self) -> bool {
        self.speeds.is_empty()
    }
}

/// Origin of the monotonic seconds the speed estimator works in (any fixed instant will do;
/// it is set an hour back so that no capture time precedes it).
static CLOCK_ORIGIN: std::sync::LazyLock<Instant> =
    std::sync::LazyLock::new(|| Instant::now().checked_sub(Duration::from_secs(3600)).unwrap_or_else(Instant::now));
