//! The project stage: each confirmed track of a frame becomes a [`RoadObject`]. The box's
//! bottom-centre (the vehicle's near face on the road) is located by the site's ground model,
//! the track's estimator (kept here between frames) filters its distance along the road and
//! gives the speed, and the object's centre — its ETSI reference point — lies half a
//! class-typical length farther along the road than the near face.

use std::collections::HashMap;
use std::sync::Arc;

use super::{
    motion_flags, Calibration, GeometryConfig, GroundModel, GroundModelChoice, KalmanSettings, SpeedEstimatorKind,
    TrackEstimator,
};
use crate::types::{class_dimensions, CameraId, CaptureTime, RoadObject, TrackState};

/// What the project stage keeps per track between frames.
struct TrackGeometry {
    estimator: TrackEstimator,
    /// Frame index of the last observation.
    last_frame: u64,
    /// Lateral offset, smoothed over about half a second, and the stream time it is for.
    lateral_m: f64,
    lateral_us: i64,
    /// The track's birth (stream µs): ids are recycled, a new birth is a new vehicle.
    born_us: i64,
    /// When this road-space state started (stream µs): the track's first frame out of the
    /// image tracker, or its last restart.
    started_us: i64,
}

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
    /// The calibrated road across (lateral m, min..max), where the ground model knows it.
    road_band_m: Option<(f64, f64)>,
    /// Frames after its last observation when a track's estimator is forgotten (the tracker
    /// cannot bring the track back later than this).
    forget_after_frames: u64,
    /// Track id → its estimator state.
    estimators: HashMap<u16, TrackGeometry>,
    /// A lateral jump larger than this between frames is another vehicle (m).
    lateral_gate_m: f64,
    /// Measurements the gates kept off the estimates, over the projector's life.
    rejected: u64,
    restarts: u64,
}

impl Projector {
    pub fn new(
        camera: CameraId,
        calibration: Arc<Calibration>,
        heading_deg: f64,
        cfg: &GeometryConfig,
        forget_after_frames: u64,
    ) -> Self {
        let ground = calibration.ground_model(heading_deg, cfg.ground_model == GroundModelChoice::Line);
        let calibration_rmse_m = calibration.residual_rmse_m(&ground);
        let max_report_range_m = report_range_m(&calibration, cfg);
        let lane_width_m = calibration.file.road.as_ref().and_then(|r| r.lane_width_m);
        let road_band_m = match (&ground, calibration.file.ground.as_ref()) {
            (GroundModel::Plane { .. }, Some(g)) => g.lateral_min_m.zip(g.lateral_max_m),
            _ => None,
        };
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
            road_band_m,
            forget_after_frames,
            estimators: HashMap::with_capacity(64),
            // Half a lane, at least 1.5 m: a vehicle changing lanes moves ~1 m/s sideways, a
            // tracker that hands an id to an overtaking vehicle makes it jump a whole lane.
            lateral_gate_m: lane_width_m.map_or(1.5, |w| (0.5 * w).max(1.5)),
            rejected: 0,
            restarts: 0,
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

    /// Estimators restarted because the track's box jumped to another lane (an id handed over).
    pub fn restarts(&self) -> u64 {
        self.restarts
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
        let bottom_row = self.calibration.image_height as f32 - 2.0;
        for st in tracks {
            // A box cut by the bottom of the frame does not show where the vehicle meets the
            // road: it is no measurement (the estimate coasts), and a track known only so is
            // not reported.
            let truncated = st.detection_bbox.y2 >= bottom_row;
            if truncated && !self.estimators.contains_key(&st.track_id) {
                continue;
            }
            // The measurement: this frame's detection (the tracker's filtered box lags).
            let (u, v) = st.detection_bbox.bottom_centre();
            let (u, v) = (u as f64, v as f64);
            let Some(contact) = self.ground.locate(u, v) else { continue };
            let slope = self.ground.along_slope_m_per_px(u, v).unwrap_or(f64::INFINITY);
            let sd_m = ((slope * self.edge_noise_px).powi(2) + self.calibration_rmse_m.powi(2)).sqrt();
            if !sd_m.is_finite() {
                continue;
            }
            // A coasting track (no detection this frame) has nothing new to measure.
            let measured = st.matched && !truncated;
            let (kind, min_interval_us) = (self.kind, self.min_interval_us);
            let start = |settings: &KalmanSettings| TrackGeometry {
                estimator: TrackEstimator::start(kind, min_interval_us, t_us, contact.along_m, sd_m, settings),
                last_frame: frame,
                lateral_m: contact.lateral_m,
                lateral_us: t_us,
                born_us: st.first_seen.stream_us,
                started_us: t_us,
            };
            let track = match self.estimators.entry(st.track_id) {
                std::collections::hash_map::Entry::Occupied(e) => {
                    let track = e.into_mut();
                    if track.born_us != st.first_seen.stream_us {
                        // A recycled id: another vehicle than the one this state was for.
                        *track = start(&self.settings);
                    } else if measured && (contact.lateral_m - track.lateral_m).abs() > self.lateral_gate_m {
                        // The box is now on another vehicle: its history says nothing about this one.
                        *track = start(&self.settings);
                        self.restarts += 1;
                    } else if measured {
                        if track.estimator.observe(t_us, contact.along_m, sd_m, &self.settings).is_err() {
                            self.rejected += 1;
                        }
                        let k = 1.0 - (-((t_us - track.lateral_us).max(0) as f64) / LATERAL_SMOOTHING_US).exp();
                        track.lateral_m += k * (contact.lateral_m - track.lateral_m);
                        track.lateral_us = t_us;
                    }
                    track
                }
                std::collections::hash_map::Entry::Vacant(e) => e.insert(start(&self.settings)),
            };
            track.last_frame = frame;
            let estimator = &track.estimator;
            let est = estimator.estimate_at(t_us, &self.settings);
            let dimensions = class_dimensions(st.class);
            let half = dimensions.length_m / 2.0;
            let distance_m = est.distance_m + half;
            let distance_sd_m = est.distance_sd_m.hypot(dimensions.length_sd_m / 2.0);
            let ((east_m, north_m), direction) = self.ground.road().point_at(distance_m, contact.lateral_m);
            let (moving, approaching) = motion_flags(est.speed_mps, self.moving_threshold_mps);
            out.push(RoadObject {
                camera: self.camera.clone(),
                track_id: st.track_id,
                class_id: st.class_id,
                class: st.class,
                class_name: st.label,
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
                travel: est.travel,
                tracked_s: (t_us - track.started_us).max(0) as f64 * 1e-6,
                extrapolated: contact.extrapolated,
                // Radial from the calibration origin, as the CPM's sensor region is a radial
                // sector; and on the calibrated road: a car in a driveway beyond the kerb is
                // no road user, and the ground model is extrapolated there.
                reportable: east_m.hypot(north_m) <= self.max_report_range_m
                    && self.road_band_m.is_none_or(|(lo, hi)| (lo..=hi).contains(&contact.lateral_m)),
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
        if frame.is_multiple_of(64) {
            let horizon = self.forget_after_frames;
            self.estimators.retain(|_, t| frame.saturating_sub(t.last_frame) <= horizon);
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

/// Time constant of the lateral smoothing (µs).
const LATERAL_SMOOTHING_US: f64 = 500_000.0;

/// The reporting range: `geometry.max_report_range_m`, or the calibrated range plus the margin.
pub fn report_range_m(calibration: &Calibration, cfg: &GeometryConfig) -> f64 {
    cfg.max_report_range_m.unwrap_or_else(|| calibration.max_distance_m() * (1.0 + cfg.report_margin_pct / 100.0))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::calibration::{
        CalibrationFile, DistanceSection, GroundSection, ReferenceLineSection, RoadSection,
    };
    use crate::types::BBox;

    /// A camera over a flat road running north along east = 0: north = 4000 / (v − 100),
    /// east = 8 (u − 320) / (v − 100) — a homography written down, not fitted.
    fn calibration() -> Arc<Calibration> {
        let file = CalibrationFile {
            format_version: 1,
            camera: "t".into(),
            image_width: 640,
            image_height: 360,
            reference_line: ReferenceLineSection { points: vec![[320.0, 360.0], [320.0, 110.0]] },
            distance: DistanceSection {
                basis: crate::geometry::DistanceBasis::Inverse,
                order: 1,
                coefficients: vec![0.26, -0.001],
                s_min: 0.0,
                s_max: 250.0,
            },
            residuals: None,
            road: Some(RoadSection {
                origin_deg: [52.0, 10.0],
                centre_line_m: vec![[0.0, -50.0], [0.0, 500.0]],
                lane_width_m: Some(3.5),
            }),
            ground: Some(GroundSection {
                homography: [[8.0, 0.0, -2560.0], [0.0, 0.0, 4000.0], [0.0, 1.0, -100.0]],
                w_sign: 1.0,
                along_min_m: 5.0,
                along_max_m: 100.0,
                points: 20,
                lanes: 2,
                lateral_min_m: Some(-5.25),
                lateral_max_m: Some(1.75),
                rmse_m: 0.1,
                loo_cv_rmse_m: 0.1,
                loo_cv_along_rmse_m: 0.1,
            }),
            provenance: None,
        };
        Arc::new(Calibration::from_file(file, std::path::Path::new("t.toml")).unwrap())
    }

    /// A car box whose bottom-centre sees the ground at (east, north).
    fn car_at(east: f64, north: f64) -> BBox {
        let v = 100.0 + 4000.0 / north;
        let u = 320.0 + east * (v - 100.0) / 8.0;
        let h = 6000.0 / north;
        BBox { x1: (u - h) as f32, y1: (v - h) as f32, x2: (u + h) as f32, y2: v as f32 }
    }

    fn track(id: u16, bbox: BBox, born: CaptureTime) -> TrackState {
        TrackState {
            track_id: id,
            bbox,
            detection_bbox: bbox,
            confidence: 0.9,
            class_id: 2,
            class: Some(v2x::road_class::RoadClass::Car),
            label: "car",
            first_seen: born,
            matched: true,
        }
    }

    fn projector() -> Projector {
        Projector::new(CameraId { name: "t".into(), sensor_id: 1 }, calibration(), 0.0, &GeometryConfig::default(), 32)
    }

    #[test]
    fn ground_plane_places_the_centre_in_its_lane_and_estimates_speed() {
        let mut p = projector();
        let start = CaptureTime::now();
        let mut out = Vec::new();
        // A car 3.5 m east of the calibrated lane approaching at 20 m/s from 60 m.
        for f in 0..50u64 {
            let at = CaptureTime::after(&start, std::time::Duration::from_millis(40 * f));
            p.project(f, at, &[track(1, car_at(3.5, 60.0 - 0.8 * f as f64), start)], &mut out);
        }
        let o = &out[0];
        // The contact point is the near face: the centre lies half a car length (4.5 m) beyond.
        assert!((o.contact_distance_m - 20.8).abs() < 0.05, "{}", o.contact_distance_m);
        assert!((o.distance_m - (20.8 + 2.25)).abs() < 0.3, "{}", o.distance_m);
        assert!((o.lateral_m + 3.5).abs() < 0.05 && o.lane == Some(-1), "{} {:?}", o.lateral_m, o.lane);
        assert!((o.east_m - 3.5).abs() < 0.05 && (o.north_m - o.distance_m).abs() < 1e-9);
        let v = o.speed_mps.unwrap();
        assert!((v + 20.0).abs() < 0.5 && o.approaching, "{v}");
        assert!(o.speed_sd_mps.unwrap() > 0.0 && o.distance_sd_m > 0.0 && o.reportable);
    }

    #[test]
    fn recycled_ids_lane_jumps_truncated_boxes_and_range() {
        let mut p = projector();
        let start = CaptureTime::now();
        let at = |f: u64| CaptureTime::after(&start, std::time::Duration::from_millis(40 * f));
        let mut out = Vec::new();
        for f in 0..30u64 {
            p.project(f, at(f), &[track(3, car_at(0.0, 30.0 + 0.6 * f as f64), start)], &mut out);
        }
        assert!(out[0].speed_mps.is_some());
        // The id comes back for another vehicle (a new birth): no speed inherited.
        let reborn = at(30);
        p.project(30, at(30), &[track(3, car_at(0.0, 40.0), reborn)], &mut out);
        assert_eq!(out[0].speed_mps, None);
        assert!((out[0].contact_distance_m - 40.0).abs() < 0.1 && (out[0].distance_m - 42.25).abs() < 0.1);
        for f in 31..70u64 {
            p.project(f, at(f), &[track(3, car_at(0.0, 40.0 - 0.4 * (f - 30) as f64), reborn)], &mut out);
        }
        assert!(out[0].speed_mps.is_some());
        // The tracker hands the id to a vehicle one lane over: the estimate restarts.
        p.project(70, at(70), &[track(3, car_at(3.5, 24.0), reborn)], &mut out);
        assert_eq!((out[0].speed_mps, p.restarts()), (None, 1));
        // A new track whose box is cut by the bottom of the frame is not reported.
        let cut = BBox { x1: 300.0, y1: 300.0, x2: 400.0, y2: 360.0 };
        p.project(71, at(71), &[track(9, cut, at(71))], &mut out);
        assert!(out.is_empty());
        // Beyond the calibrated range plus the 10 % margin: tracked, not reportable.
        p.project(72, at(72), &[track(10, car_at(0.0, 120.0), at(72))], &mut out);
        assert!(!out[0].reportable && out[0].extrapolated);
    }

    /// The calibration covers lane 0 and the lane east of it (lateral −5.25..1.75 m): a car
    /// parked in a driveway 8 m east is tracked but not reported; one at the west kerb is.
    #[test]
    fn objects_beyond_the_calibrated_road_are_not_reportable() {
        let mut p = projector();
        let start = CaptureTime::now();
        let mut out = Vec::new();
        p.project(
            0,
            start,
            &[
                track(1, car_at(8.0, 30.0), start),
                track(2, car_at(-1.5, 30.0), start),
                track(3, car_at(5.0, 30.0), start),
            ],
            &mut out,
        );
        let reportable: Vec<(u16, bool)> = out.iter().map(|o| (o.track_id, o.reportable)).collect();
        assert_eq!(
            reportable,
            vec![(1, false), (2, true), (3, true)],
            "{:?}",
            out.iter().map(|o| o.lateral_m).collect::<Vec<_>>()
        );
    }
}
