//! What flows between the stages: frames, detections, tracks and road objects.
//!
//! This module sits on the ground floor of the house: every stage imports it, and a stage
//! imports no later stage (ARCHITECTURE.md, checked by `tests/architecture.rs`). Only
//! `pipeline` knows them all.

use std::time::{Duration, Instant, SystemTime};

use opencv::core as cv_core;
use v2x::road_class::RoadClass;

/// Which camera of the pole, by its configured name and its CPM sensor id.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct CameraId {
    /// Shared, so that cloning it into every object costs no allocation.
    pub name: std::sync::Arc<str>,
    pub sensor_id: u8,
}

/// When a frame was read: a monotonic instant for durations (immune to NTP steps) and the UTC
/// wall-clock time for what goes on air. Both are taken together, at capture.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CaptureTime {
    pub mono: Instant,
    pub utc: SystemTime,
    /// The frame's time on its source's own timeline, in whole microseconds: the presentation
    /// time for a recording (plus the loop offset), the time since the source opened for a live
    /// camera. Estimators difference this, never the wall or process clock, so that a
    /// recording gives the same numbers on every run (integer-exact intervals).
    pub stream_us: i64,
}

/// Origin of the stream time of [`CaptureTime::now`] (captures outside a source).
static PROCESS_ORIGIN: std::sync::LazyLock<Instant> = std::sync::LazyLock::new(Instant::now);

impl CaptureTime {
    pub fn now() -> Self {
        let mono = Instant::now();
        Self {
            mono,
            utc: SystemTime::now(),
            stream_us: mono.saturating_duration_since(*PROCESS_ORIGIN).as_micros() as i64,
        }
    }

    /// A capture `at` after `start` on the source's timeline.
    pub fn after(start: &CaptureTime, at: Duration) -> Self {
        Self { mono: start.mono + at, utc: start.utc + at, stream_us: at.as_micros() as i64 }
    }

    /// The same capture, `by` earlier on every clock (tests and replays).
    pub fn earlier(&self, by: Duration) -> Self {
        Self { mono: self.mono - by, utc: self.utc - by, stream_us: self.stream_us - by.as_micros() as i64 }
    }

    /// Seconds between two captures, on the monotonic clock.
    pub fn seconds_since(&self, earlier: &CaptureTime) -> f64 {
        self.mono.saturating_duration_since(earlier.mono).as_secs_f64()
    }

    pub fn age(&self, now: Instant) -> Duration {
        now.saturating_duration_since(self.mono)
    }
}

/// One colour frame as read from a source (BGR, 8 bits, continuous).
pub struct Frame {
    pub index: u64,
    pub captured: CaptureTime,
    pub image: cv_core::Mat,
}

/// An axis-aligned box in full-frame pixels.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct BBox {
    pub x1: f32,
    pub y1: f32,
    pub x2: f32,
    pub y2: f32,
}

impl BBox {
    pub fn width(&self) -> f32 {
        (self.x2 - self.x1).max(0.0)
    }
    pub fn height(&self) -> f32 {
        (self.y2 - self.y1).max(0.0)
    }
    pub fn area(&self) -> f32 {
        self.width() * self.height()
    }
    pub fn iou(&self, o: &BBox) -> f32 {
        let iw = (self.x2.min(o.x2) - self.x1.max(o.x1)).max(0.0);
        let ih = (self.y2.min(o.y2) - self.y1.max(o.y1)).max(0.0);
        let inter = iw * ih;
        let union = self.area() + o.area() - inter;
        if union <= 0.0 {
            0.0
        } else {
            inter / union
        }
    }
    /// The bottom-centre pixel: where the object touches the road (seed paper §III).
    pub fn bottom_centre(&self) -> (f32, f32) {
        ((self.x1 + self.x2) * 0.5, self.y2)
    }
    pub fn as_array(&self) -> [f32; 4] {
        [self.x1, self.y1, self.x2, self.y2]
    }
}

/// One detector output after decode and NMS, in full-frame pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    pub bbox: BBox,
    pub confidence: f32,
    /// The model's class index, and what it is: its label and the road user it names
    /// (`None`: not a road user, e.g. COCO's "dog"; see `detect::labels`).
    pub class_id: u32,
    pub class: Option<RoadClass>,
    pub label: &'static str,
}

/// A confirmed track's state after this frame's update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackState {
    /// Unique across both cameras, fits a CPM objectId.
    pub track_id: u16,
    /// Kalman-filtered box.
    pub bbox: BBox,
    /// The detection the track matched this frame: what the road-space estimator measures
    /// (the filtered box would bring the image filter's lag and correlation into it).
    pub detection_bbox: BBox,
    pub confidence: f32,
    /// The class the track's detections voted for (model index, road class, label).
    pub class_id: u32,
    pub class: Option<RoadClass>,
    pub label: &'static str,
    /// When the track was born (first detection), for the CPM objectAge.
    pub first_seen: CaptureTime,
    /// Whether this frame had a detection for the track (false while coasting).
    pub matched: bool,
}

/// A track's direction of travel along the road, known once the filter's speed lies more than
/// 1.96 σ from zero (one-sided, so the sign is wrong at most 2.5 % of the time): usually long
/// before the speed itself has converged (`converged_speed_sd_mps`). The CPM sends it as the
/// polar velocity's direction, so that the robot learns early which way a new track goes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Travel {
    /// The filter's signed speed (m/s, positive when receding) and its standard deviation.
    pub speed_mps: f64,
    pub speed_sd_mps: f64,
}

/// The part of a camera's view that still sees, across its frame's width (0 = the left edge,
/// 1 = the right): all of it unless the image diagnosis found part of the lens covered
/// ([`crate::capture::diagnosis`]). The CPM's sector for that camera shrinks to it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeenSpan {
    pub from: f64,
    pub to: f64,
}

impl SeenSpan {
    pub const FULL: SeenSpan = SeenSpan { from: 0.0, to: 1.0 };

    pub fn is_full(&self) -> bool {
        self.from <= 0.0 && self.to >= 1.0
    }
}

/// A track turned into a position and speed on the road.
#[derive(Debug, Clone, PartialEq)]
pub struct RoadObject {
    pub camera: CameraId,
    pub track_id: u16,
    pub class_id: u32,
    pub class: Option<RoadClass>,
    /// The model's label of the class (the JSON line's `class`).
    pub class_name: &'static str,
    pub confidence: f32,
    pub bbox: BBox,
    /// Position of the bottom-centre along the reference line (pixels from the camera end).
    pub s: f64,
    /// Distance along the road (m) of the object's centre (its ETSI reference point): the
    /// estimated near-face distance plus half the class-typical length.
    pub distance_m: f64,
    /// Its standard deviation (m): the estimator's, with the length's share.
    pub distance_sd_m: f64,
    /// The measured distance of the box's ground contact point (its near face), this frame.
    pub contact_distance_m: f64,
    /// Signed speed along the road, positive when receding; `None` until the estimate has
    /// converged (three observations for the three-point estimator).
    pub speed_mps: Option<f64>,
    /// Its standard deviation; `None` where the estimator has none (three-point).
    pub speed_sd_mps: Option<f64>,
    pub moving: bool,
    pub approaching: bool,
    /// The direction of travel once the estimator knows it at 95 % (often before `speed_mps`).
    pub travel: Option<Travel>,
    /// How long the road-space estimate has followed it (s): from the track's first frame out
    /// of the image tracker (or the estimate's last restart) to this frame. The CPM's track
    /// confirmation counts this, not `first_seen` (the first detection, which the image
    /// tracker may have held tentative for a long time).
    pub tracked_s: f64,
    /// The distance came from outside the calibrated range.
    pub extrapolated: bool,
    /// Within the reporting range: only such objects go into CPMs.
    pub reportable: bool,
    /// Centre on the ground, East/North metres from the calibration origin.
    pub east_m: f64,
    pub north_m: f64,
    /// Offset from the calibrated lane's centre (m, left of the road direction positive), and
    /// the lane it makes (0 = calibrated lane), where the calibration knows the lane width.
    pub lateral_m: f64,
    pub lane: Option<i32>,
    /// Unit vector (East, North) of the road direction (increasing distance) at the object.
    pub direction: (f64, f64),
    /// Class-typical length and width (m) with their standard deviations.
    pub dimensions: ClassDimensions,
    pub frame: u64,
    pub captured: CaptureTime,
    pub first_seen: CaptureTime,
}

/// Two standard deviations, rounded up a little: the 95 % level the CDD confidences use
/// (1.96 σ for a normal error).
pub const Z95: f64 = 1.96;

impl RoadObject {
    /// A car at `distance_m` on the ray from the pole along `heading_deg`, with a 0.5 m distance
    /// and 0.5 m/s speed standard deviation: what tests and tools build objects from.
    pub fn on_ray(
        camera: CameraId,
        track_id: u16,
        distance_m: f64,
        speed_mps: Option<f64>,
        heading_deg: f64,
        captured: CaptureTime,
    ) -> Self {
        let h = heading_deg.to_radians();
        let direction = (h.sin(), h.cos());
        Self {
            camera,
            track_id,
            class_id: 2,
            class: Some(RoadClass::Car),
            class_name: "car",
            confidence: 0.8,
            bbox: BBox::default(),
            s: 0.0,
            distance_m,
            distance_sd_m: 0.5,
            contact_distance_m: distance_m - 2.25,
            speed_mps,
            speed_sd_mps: speed_mps.map(|_| 0.5),
            moving: speed_mps.is_some_and(|v| v.abs() > 3.0),
            approaching: speed_mps.is_some_and(|v| v < -3.0),
            travel: speed_mps.filter(|v| v.abs() > Z95 * 0.5).map(|v| Travel { speed_mps: v, speed_sd_mps: 0.5 }),
            tracked_s: 0.0,
            extrapolated: false,
            reportable: true,
            east_m: distance_m * direction.0,
            north_m: distance_m * direction.1,
            lateral_m: 0.0,
            lane: None,
            direction,
            dimensions: class_dimensions(Some(RoadClass::Car)),
            frame: 0,
            captured,
            first_seen: captured,
        }
    }

    /// Radius (m) of the 95 % position confidence, from the estimator's covariance: reported in
    /// the CPM and drawn in the live view.
    pub fn position_confidence_m(&self) -> f64 {
        Z95 * self.distance_sd_m.max(self.dimensions.width_sd_m)
    }

    /// 95 % confidence of the speed (m/s), where the estimator has one.
    pub fn speed_confidence_mps(&self) -> Option<f64> {
        self.speed_sd_mps.map(|sd| Z95 * sd)
    }
}

/// Class-typical size of a road user: a camera box gives no length, so the CPM's
/// objectDimensionX/Y and the half-length shift to the centre use these (with honest spreads).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ClassDimensions {
    pub length_m: f64,
    pub width_m: f64,
    pub length_sd_m: f64,
    pub width_sd_m: f64,
}

/// Typical dimensions per road class: EU passenger cars 3.6–5.2 m × 1.6–2.0 m (a 4.5 m mean),
/// vans 5–6 m × 2.0 m (N1: Sprinter, Transit), city buses 12 m; a detector's "truck" (COCO's)
/// spans pickups and vans (5–6 m) to rigid lorries (7–12 m), hence 6.5 m with a wide spread;
/// motorcycles 2.1 m, bicycles 1.8 m, people 0.5 m; a road user of no known class gets a car's
/// size with wide spreads.
pub fn class_dimensions(class: Option<RoadClass>) -> ClassDimensions {
    let (length_m, width_m, length_sd_m, width_sd_m) = match class {
        Some(RoadClass::Pedestrian) => (0.5, 0.5, 0.2, 0.2),
        Some(RoadClass::Bicycle) => (1.8, 0.6, 0.2, 0.1),
        Some(RoadClass::Car) => (4.5, 1.8, 0.4, 0.1),
        Some(RoadClass::Motorcycle) => (2.1, 0.8, 0.2, 0.1),
        Some(RoadClass::Van) => (5.5, 2.0, 0.6, 0.1),
        Some(RoadClass::Bus) => (12.0, 2.55, 1.0, 0.05),
        Some(RoadClass::Truck) => (6.5, 2.2, 2.0, 0.3),
        None => (4.5, 1.8, 1.0, 0.3),
    };
    ClassDimensions { length_m, width_m, length_sd_m, width_sd_m }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iou_of_known_boxes() {
        let a = BBox { x1: 0.0, y1: 0.0, x2: 10.0, y2: 10.0 };
        let b = BBox { x1: 5.0, y1: 0.0, x2: 15.0, y2: 10.0 };
        assert!((a.iou(&b) - 50.0 / 150.0).abs() < 1e-6);
        assert_eq!(a.iou(&BBox { x1: 20.0, y1: 20.0, x2: 30.0, y2: 30.0 }), 0.0);
        assert_eq!(a.bottom_centre(), (5.0, 10.0));
    }
}
