//! What flows between the stages: frames, detections, tracks and road objects.
//!
//! This module sits on the ground floor of the house: every stage imports it, and a stage
//! imports no later stage (ARCHITECTURE.md, checked by `tests/architecture.rs`). Only
//! `pipeline` knows them all.

use std::time::{Duration, Instant, SystemTime};

use opencv::core as cv_core;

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
}

impl CaptureTime {
    pub fn now() -> Self {
        Self { mono: Instant::now(), utc: SystemTime::now() }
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
    pub class_id: u32,
}

/// A confirmed track's state after this frame's update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackState {
    /// Unique across both cameras, fits a CPM objectId.
    pub track_id: u16,
    /// Kalman-filtered box.
    pub bbox: BBox,
    pub confidence: f32,
    pub class_id: u32,
    /// When the track was born (first detection), for the CPM objectAge.
    pub first_seen: CaptureTime,
    /// Whether this frame had a detection for the track (false while coasting).
    pub matched: bool,
}

/// A track turned into a position and speed along the road.
#[derive(Debug, Clone, PartialEq)]
pub struct RoadObject {
    pub camera: CameraId,
    pub track_id: u16,
    pub class_id: u32,
    pub class_name: &'static str,
    pub confidence: f32,
    pub bbox: BBox,
    /// Position of the bottom-centre along the reference line (pixels from the camera end).
    pub s: f64,
    pub distance_m: f64,
    /// Signed speed along the road, positive when receding; `None` until three observations.
    pub speed_mps: Option<f64>,
    pub moving: bool,
    pub approaching: bool,
    /// The distance came from outside the calibrated s-range.
    pub extrapolated: bool,
    pub frame: u64,
    pub captured: CaptureTime,
    pub first_seen: CaptureTime,
}

impl RoadObject {
    /// Radius (m) of the 95 % position confidence reported in the CPM and drawn in the live view.
    /// Distance uncertainty grows with distance (pixel quantisation under perspective); 5 % of d,
    /// at least 0.5 m, doubled outside the calibrated range, is a stated assumption until the
    /// calibration residuals say more.
    pub fn position_confidence_m(&self) -> f64 {
        (0.05 * self.distance_m.abs()).max(0.5) * if self.extrapolated { 2.0 } else { 1.0 }
    }
}

/// COCO class names, index = class id (the Ultralytics export order).
pub const COCO_NAMES: [&str; 80] = [
    "person", "bicycle", "car", "motorcycle", "airplane", "bus", "train", "truck", "boat", "traffic light",
    "fire hydrant", "stop sign", "parking meter", "bench", "bird", "cat", "dog", "horse", "sheep", "cow",
    "elephant", "bear", "zebra", "giraffe", "backpack", "umbrella", "handbag", "tie", "suitcase", "frisbee",
    "skis", "snowboard", "sports ball", "kite", "baseball bat", "baseball glove", "skateboard", "surfboard",
    "tennis racket", "bottle", "wine glass", "cup", "fork", "knife", "spoon", "bowl", "banana", "apple",
    "sandwich", "orange", "broccoli", "carrot", "hot dog", "pizza", "donut", "cake", "chair", "couch",
    "potted plant", "bed", "dining table", "toilet", "tv", "laptop", "mouse", "remote", "keyboard", "cell phone",
    "microwave", "oven", "toaster", "sink", "refrigerator", "book", "clock", "vase", "scissors", "teddy bear",
    "hair drier", "toothbrush",
];

pub fn class_name(class_id: u32) -> &'static str {
    COCO_NAMES.get(class_id as usize).copied().unwrap_or("unknown")
}

pub fn class_id_by_name(name: &str) -> Option<u32> {
    COCO_NAMES.iter().position(|&n| n == name).map(|i| i as u32)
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
