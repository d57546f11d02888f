//! The project stage: each confirmed track of a frame becomes a [`RoadObject`]. The box's
//! bottom-centre (the vehicle's near face on the road) is located by the site's ground model,
//! the track's estimator (kept here between frames) filters its distance along the road and
//! gives the speed, and the object's centre — its ETSI reference point — lies half a
//! class-typical length farther along the road than the near face.

use std::collections::HashMap;
use std::sync::Arc;

use super::{motion_flags, Calibration, GeometryConfig, GroundModel, GroundModelChoice, KalmanSettings, SpeedEstimatorKind, TrackEstimator};
use crate::types::{class_dimensions, class_name, CameraId, CaptureTime, RoadObject, TrackState};

/// Per-camera projection with the per-track estimator state.
pub struct Projector {
    camera: CameraId,
    calibration: Arc<Calibration>,
    ground: GroundModel,
    kind: SpeedEstimatorKind,
    settings: KalmanSettings,
    moving_threshold_mps: f64,
    min_interval_us: i64,
    edge_noise_px: f64,
    calibration_rmse_m: f64,
    max_report_range_m: f64,
    lane_width_m: Option<f64>,
    /// Frames after its last observation when a track's estimator is forgotten (the tracker
    /// cannot bring the track back later than this).
    forget_after_frames: u64,
    /// Track id → (estimator, frame index of the last observation).
    estimators: HashMap<u16, (TrackEstimator, u64)>,
    /// Measurements the gates kept off the estimates, over the projector's life.
    rejected: u64,
}

impl Projector {
    pub fn new(camera: CameraId, calibration: Arc<Calibration>, heading_deg: f64, cfg: &GeometryConfig, forget_after_frames: u64) -> Self {
        let ground = calibration.ground_model(heading_deg, cfg.ground_model == GroundModelChoice::Line);
        let calibration_rmse_m = calibration.residual_rmse_m(&ground);
        let max_report_range_m = report_range_m(&calibration, cfg);
        let lane_width_m = calibration.file.road.as_ref().and_then(|r| r.lane_width_m);
        Self {
            camera,
            ground,
            kind: cfg.speed_estimator,
            settings: KalmanSettings::from_config(cfg),
            moving_threshold_mps: cfg.moving_threshold_mps,
            min_interval_us: cfg.speed_sample_interval_ms as i64 * 1000,
            edge_noise_px: cfg.bottom_edge_noise_px,
            calibration_rmse_m,
            max_report_range_m,
            lane_width_m,
            forget_after_frames,
            estimators: HashMap::with_capacity(64),
            rejected: 0,
            calibration,
        }
    }

    pub fn calibration(&self) -> &Calibration {
        &self.calibration
    }

    pub fn ground(&self) -> &GroundModel {
        &self.ground
    }

    /// The farthest an object may be from the calibration origin (radially) to be reported.
    pub fn max_report_range_m(&self) -> f64 {
        self.max_report_range_m
    }

    /// Measurements rejected by the plausibility gates so far.
    pub fn rejected_measurements(&self) -> u64 {
        self.rejected
    }

    /// Projects this frame's tracks into `out` (cleared first). A box whose bottom edge sees no
    /// ground (at or above the horizon) gives no object.
    pub fn project(&mut self, frame: u64, captured: CaptureTime, tracks: &[TrackState], out: &mut Vec<RoadObject>) {
        out.clear();
        let t_us = captured.stream_us;
        // The tracker's box is smoothed: a detection cut by the frame may come out a few rows
        // above the edge, hence the margin (1.5 % of the height).
        let bottom_row = self.calibration.image_height as f32 * 0.985 - 1.0;
        for st in tracks {
            // A box cut by the bottom of the frame does not show where the vehicle meets the
            // road: it is no measurement (the estimate coasts), and a track known only so is
            // not reported.
            let truncated = st.bbox.y2 >= bottom_row;
            if truncated && !self.estimators.contains_key(&st.track_id) {
                continue;
            }
            let (u, v) = st.bbox.bottom_centre();
            let (u, v) = (u as f64, v as f64);
            let Some(contact) = self.ground.locate(u, v) else { continue };
            let slope = self.ground.along_slope_m_per_px(u, v).unwrap_or(f64::INFINITY);
            let sd_m = ((slope * self.edge_noise_px).powi(2) + self.calibration_rmse_m.powi(2)).sqrt();
            if !sd_m.is_finite() {
                continue;
            }
            // A coasting track (no detection this frame) has nothing new to measure.
            let (estimator, last) = match self.estimators.entry(st.track_id) {
                std::collections::hash_map::Entry::Occupied(e) => {
                    let slot = e.into_mut();
                    if st.matched && !truncated && slot.0.observe(t_us, contact.along_m, sd_m, &self.settings).is_err() {
                        self.rejected += 1;
                    }
                    slot
                }
                std::collections::hash_map::Entry::Vacant(e) => e.insert((
                    TrackEstimator::start(self.kind, self.min_interval_us, t_us, contact.along_m, sd_m, &self.settings),
                    frame,
                )),
            };
            *last = frame;
            let est = estimator.estimate_at(t_us, &self.settings);
            let dimensions = class_dimensions(st.class_id);
            let half = dimensions.length_m / 2.0;
            let distance_m = est.distance_m + half;
            let distance_sd_m = est.distance_sd_m.hypot(dimensions.length_sd_m / 2.0);
            let ((east_m, north_m), direction) = self.ground.road().point_at(distance_m, contact.lateral_m);
            let (moving, approaching) = motion_flags(est.speed_mps, self.moving_threshold_mps);
            out.push(RoadObject {
                camera: self.camera.clone(),
                track_id: st.track_id,
                class_id: st.class_id,
                class_name: class_name(st.class_id),
                confidence: st.confidence,
                bbox: st.bbox,
                s: self.calibration.line.project(u, v),
                distance_m,
                distance_sd_m,
                contact_distance_m: contact.along_m,
                speed_mps: est.speed_mps,
                speed_sd_mps: est.speed_sd_mps,
                moving,
                approaching,
                extrapolated: contact.extrapolated,
                // Radial from the calibration origin, as the CPM's sensor region is a radial sector.
                reportable: east_m.hypot(north_m) <= self.max_report_range_m,
                east_m,
                north_m,
                lateral_m: contact.lateral_m,
                lane: self.lane_width_m.map(|w| (contact.lateral_m / w).round() as i32),
                direction,
                dimensions,
                frame,
                captured,
                first_seen: st.first_seen,
            });
        }
        // Forget estimators of tracks that cannot come back.
        if frame % 64 == 0 {
            let horizon = self.forget_after_frames;
            self.estimators.retain(|_, (_, last)| frame.saturating_sub(*last) <= horizon);
        }
    }

    /// Tracks whose estimator state is held.
    pub fn len(&self) -> usize {
        self.estimators.len()
    }

    pub fn is_empty(&self) -> bool {
        self.estimators.is_empty()
    }
}

/// The reporting range: `geometry.max_report_range_m`, or the calibrated range plus the margin.
pub fn report_range_m(calibration: &Calibration, cfg: &GeometryConfig) -> f64 {
    cfg.max_report_range_m.unwrap_or_else(|| calibration.max_distance_m() * (1.0 + cfg.report_margin_pct / 100.0))
}
