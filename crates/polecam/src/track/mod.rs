//! Multi-object tracking per camera in the style of ByteTrack (Zhang et al., ECCV 2022):
//! a Kalman filter per track and two association stages by IoU, first with the confident
//! detections, then with the low-score ones (which keep occluded tracks alive instead of
//! spawning new ones). Association is greedy by descending IoU, which for the few, well
//! separated boxes of a road scene gives the same pairs as the Hungarian solver.
//!
//! Track ids come from one [`IdAllocator`] shared by both cameras, so they are unique on the
//! pole and fit a CPM `objectId` (1..=65535); after wrapping, ids still alive are skipped.

pub mod kalman;

use std::collections::HashSet;
use std::sync::{Arc, Mutex};
use v2x::road_class::RoadClass;

use serde::Deserialize;

use crate::types::{BBox, CaptureTime, Detection, TrackState};
use crate::validation::Problems;
use kalman::KalmanBox;
use v2x::sync::Locked;

/// `[tracker]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerConfig {
    /// Detections at or above this score open and extend tracks (ByteTrack first stage).
    pub high_threshold: f32,
    /// Detections between low and high only extend existing tracks (second stage).
    pub low_threshold: f32,
    /// Minimum IoU between a predicted track box and a detection to associate them.
    pub match_iou: f32,
    /// Matches needed before a track is reported (birth).
    pub min_hits: u32,
    /// Frames a track may coast without a detection before it dies.
    pub max_lost_frames: u32,
}
impl Default for TrackerConfig {
    fn default() -> Self {
        Self { high_threshold: 0.45, low_threshold: 0.1, match_iou: 0.2, min_hits: 3, max_lost_frames: 30 }
    }
}

impl TrackerConfig {
    pub fn validate(&self, problems: &mut Problems) {
        let t = self;
        problems.require(
            0.0 < t.low_threshold && t.low_threshold <= t.high_threshold && t.high_threshold <= 1.0,
            "tracker.low_threshold / tracker.high_threshold",
            format!("{} / {}", t.low_threshold, t.high_threshold),
            "need 0 < low <= high <= 1",
        );
        problems.require(t.min_hits > 0, "tracker.min_hits", t.min_hits, "must be at least 1");
    }
}

/// Hands out track ids 1..=65535, wrapping, never one that is still alive.
#[derive(Debug)]
pub struct IdAllocator {
    next: u16,
    live: HashSet<u16>,
}

impl Default for IdAllocator {
    fn default() -> Self {
        Self { next: 1, live: HashSet::new() }
    }
}

impl IdAllocator {
    pub fn shared() -> Arc<Mutex<IdAllocator>> {
        Arc::new(Mutex::new(Self::default()))
    }

    /// Starts counting at `next` (tests exercise the wrap).
    pub fn starting_at(next: u16) -> Self {
        Self { next: next.max(1), live: HashSet::new() }
    }

    /// `None` only when all 65535 ids are alive.
    pub fn allocate(&mut self) -> Option<u16> {
        for _ in 0..u16::MAX {
            let id = self.next;
            self.next = if self.next == u16::MAX { 1 } else { self.next + 1 };
            if self.live.insert(id) {
                return Some(id);
            }
        }
        None
    }

    pub fn release(&mut self, id: u16) {
        self.live.remove(&id);
    }

    pub fn live(&self) -> usize {
        self.live.len()
    }
}

#[derive(Debug, Clone)]
struct Track {
    id: Option<u16>,
    /// The detection matched this frame (the measurement, not the filtered box).
    detection: BBox,
    kf: KalmanBox,
    class_scores: [f32; 8],
    /// The class of each vote slot: model index, road class, label.
    classes: [(u32, Option<RoadClass>, &'static str); 8],
    confidence: f32,
    hits: u32,
    lost_frames: u32,
    first_seen: CaptureTime,
    matched_now: bool,
}

impl Track {
    fn vote(&mut self, d: &Detection) {
        if let Some(i) = self.classes.iter().position(|c| c.0 == d.class_id) {
            self.class_scores[i] += d.confidence;
        } else if let Some(i) = self.class_scores.iter().position(|&s| s == 0.0) {
            self.classes[i] = (d.class_id, d.class, d.label);
            self.class_scores[i] = d.confidence;
        }
    }
    /// The class with the most confidence over the track's detections.
    fn class(&self) -> (u32, Option<RoadClass>, &'static str) {
        let i = (0..8).max_by(|&a, &b| self.class_scores[a].total_cmp(&self.class_scores[b])).unwrap_or(0);
        self.classes[i]
    }
    fn bbox(&self) -> BBox {
        let [cx, cy, a, h] = self.kf.measurement();
        let w = a * h;
        BBox {
            x1: (cx - w / 2.0) as f32,
            y1: (cy - h / 2.0) as f32,
            x2: (cx + w / 2.0) as f32,
            y2: (cy + h / 2.0) as f32,
        }
    }
}

fn to_xyah(b: &BBox) -> [f64; 4] {
    let (w, h) = (b.width() as f64, b.height().max(1e-3) as f64);
    [((b.x1 + b.x2) / 2.0) as f64, ((b.y1 + b.y2) / 2.0) as f64, w / h, h]
}

pub struct Tracker {
    cfg: TrackerConfig,
    ids: Arc<Mutex<IdAllocator>>,
    tracks: Vec<Track>,
    pairs: Vec<(f32, usize, usize)>,
    det_used: Vec<bool>,
    track_used: Vec<bool>,
}

impl Tracker {
    pub fn new(cfg: TrackerConfig, ids: Arc<Mutex<IdAllocator>>) -> Self {
        Self {
            cfg,
            ids,
            tracks: Vec::with_capacity(64),
            pairs: Vec::with_capacity(256),
            det_used: Vec::new(),
            track_used: Vec::new(),
        }
    }

    /// Number of tracks held (tentative, confirmed and coasting): the soak test watches it.
    pub fn len(&self) -> usize {
        self.tracks.len()
    }

    pub fn is_empty(&self) -> bool {
        self.tracks.is_empty()
    }

    /// Advances one frame. `out` receives the confirmed tracks matched in this frame.
    pub fn update(&mut self, dets: &[Detection], captured: CaptureTime, out: &mut Vec<TrackState>) {
        out.clear();
        for t in &mut self.tracks {
            t.kf.predict(1.0);
            t.matched_now = false;
        }
        self.det_used.clear();
        self.det_used.resize(dets.len(), false);
        self.track_used.clear();
        self.track_used.resize(self.tracks.len(), false);

        // Stage 1: every track against the confident detections.
        let high = self.cfg.high_threshold;
        self.associate(dets, |d| d.confidence >= high, |_| true, self.cfg.match_iou);
        // Stage 2: tracks seen last frame against the low-score detections (ByteTrack §3.2).
        let low = self.cfg.low_threshold;
        self.associate(dets, |d| d.confidence >= low && d.confidence < high, |t| t.lost_frames == 0, 0.5);

        for (ti, t) in self.tracks.iter_mut().enumerate() {
            if !self.track_used[ti] {
                t.lost_frames += 1;
            }
        }
        // Deaths: unconfirmed tracks die at their first miss; confirmed ones after max_lost.
        let max_lost = self.cfg.max_lost_frames;
        let min_hits = self.cfg.min_hits;
        let ids = &self.ids;
        self.tracks.retain(|t| {
            let dead = if t.id.is_none() { t.lost_frames > 0 } else { t.lost_frames > max_lost };
            if dead {
                if let Some(id) = t.id {
                    ids.locked().release(id);
                }
            }
            !dead
        });
        // Births from confident detections nobody claimed.
        for (di, d) in dets.iter().enumerate() {
            if self.det_used[di] || d.confidence < high {
                continue;
            }
            let mut t = Track {
                id: None,
                kf: KalmanBox::new(to_xyah(&d.bbox)),
                class_scores: [0.0; 8],
                classes: [(u32::MAX, None, ""); 8],
                confidence: d.confidence,
                hits: 1,
                lost_frames: 0,
                first_seen: captured,
                matched_now: true,
                detection: d.bbox,
            };
            t.vote(d);
            self.tracks.push(t);
        }
        for t in &mut self.tracks {
            if t.id.is_none() && t.hits >= min_hits {
                t.id = self.ids.locked().allocate();
            }
            if let (Some(id), true) = (t.id, t.matched_now) {
                out.push(TrackState {
                    track_id: id,
                    bbox: t.bbox(),
                    detection_bbox: t.detection,
                    confidence: t.confidence,
                    class_id: t.class().0,
                    class: t.class().1,
                    label: t.class().2,
                    first_seen: t.first_seen,
                    matched: true,
                });
            }
        }
    }

    fn associate(
        &mut self,
        dets: &[Detection],
        det_ok: impl Fn(&Detection) -> bool,
        track_ok: impl Fn(&Track) -> bool,
        min_iou: f32,
    ) {
        self.pairs.clear();
        for (ti, t) in self.tracks.iter().enumerate() {
            if self.track_used[ti] || !track_ok(t) {
                continue;
            }
            let tb = t.bbox();
            for (di, d) in dets.iter().enumerate() {
                if self.det_used[di] || !det_ok(d) {
                    continue;
                }
                let iou = tb.iou(&d.bbox);
                if iou >= min_iou {
                    self.pairs.push((iou, ti, di));
                }
            }
        }
        self.pairs.sort_by(|a, b| b.0.total_cmp(&a.0));
        for &(_, ti, di) in &self.pairs {
            if self.track_used[ti] || self.det_used[di] {
                continue;
            }
            self.track_used[ti] = true;
            self.det_used[di] = true;
            let d = &dets[di];
            let t = &mut self.tracks[ti];
            t.kf.update(to_xyah(&d.bbox));
            t.vote(d);
            t.confidence = d.confidence;
            t.hits += 1;
            t.lost_frames = 0;
            t.matched_now = true;
            t.detection = d.bbox;
        }
    }
}

impl Drop for Tracker {
    fn drop(&mut self) {
        let mut ids = self.ids.locked();
        for t in &self.tracks {
            if let Some(id) = t.id {
                ids.release(id);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(x: f32, y: f32, conf: f32) -> Detection {
        Detection {
            bbox: BBox { x1: x, y1: y, x2: x + 40.0, y2: y + 30.0 },
            confidence: conf,
            class_id: 2,
            class: Some(RoadClass::Car),
            label: "car",
        }
    }

    fn cfg() -> TrackerConfig {
        TrackerConfig { high_threshold: 0.5, low_threshold: 0.1, match_iou: 0.2, min_hits: 3, max_lost_frames: 5 }
    }

    #[test]
    fn ids_are_stable_and_births_wait_for_min_hits() {
        let ids = IdAllocator::shared();
        let mut tr = Tracker::new(cfg(), ids.clone());
        let mut out = Vec::new();
        let mut seen = Vec::new();
        for f in 0..40 {
            let dets = [det(10.0 + 4.0 * f as f32, 100.0, 0.9), det(400.0 - 3.0 * f as f32, 200.0, 0.8)];
            tr.update(&dets, CaptureTime::now(), &mut out);
            if f < 2 {
                assert!(out.is_empty(), "frame {f}: reported before min_hits");
            } else {
                assert_eq!(out.len(), 2);
                seen.push((out[0].track_id.min(out[1].track_id), out[0].track_id.max(out[1].track_id)));
            }
        }
        assert!(seen.windows(2).all(|w| w[0] == w[1]), "ids changed: {seen:?}");
        assert_eq!(ids.lock().unwrap().live(), 2);
    }

    #[test]
    fn low_score_detections_keep_a_track_alive() {
        let mut tr = Tracker::new(cfg(), IdAllocator::shared());
        let mut out = Vec::new();
        for f in 0..5 {
            tr.update(&[det(10.0 + 2.0 * f as f32, 50.0, 0.9)], CaptureTime::now(), &mut out);
        }
        let id = out[0].track_id;
        // Occlusion: confidence drops to 0.3 (below high): stage 2 keeps the same id.
        for f in 5..10 {
            tr.update(&[det(10.0 + 2.0 * f as f32, 50.0, 0.3)], CaptureTime::now(), &mut out);
            assert_eq!(out.len(), 1);
            assert_eq!(out[0].track_id, id);
        }
    }

    #[test]
    fn death_after_max_lost_and_coasting_reacquires_same_id() {
        let ids = IdAllocator::shared();
        let mut tr = Tracker::new(cfg(), ids.clone());
        let mut out = Vec::new();
        for _ in 0..4 {
            tr.update(&[det(100.0, 100.0, 0.9)], CaptureTime::now(), &mut out);
        }
        let id = out[0].track_id;
        for _ in 0..3 {
            tr.update(&[], CaptureTime::now(), &mut out); // coasting: not reported
            assert!(out.is_empty());
        }
        tr.update(&[det(100.0, 100.0, 0.9)], CaptureTime::now(), &mut out);
        assert_eq!(out[0].track_id, id, "re-acquired within max_lost keeps its id");
        for _ in 0..6 {
            tr.update(&[], CaptureTime::now(), &mut out);
        }
        assert_eq!(tr.len(), 0);
        assert_eq!(ids.lock().unwrap().live(), 0, "dead track released its id");
    }

    #[test]
    fn id_allocator_wraps_and_skips_live_ids() {
        let mut a = IdAllocator::starting_at(65_534);
        assert_eq!(a.allocate(), Some(65_534));
        assert_eq!(a.allocate(), Some(65_535));
        assert_eq!(a.allocate(), Some(1)); // wraps past 65535, never 0
        let mut b = IdAllocator::starting_at(65_535);
        let live = b.allocate().unwrap(); // 65535 stays alive
        assert_eq!(live, 65_535);
        for _ in 0..65_534 {
            let id = b.allocate().unwrap();
            b.release(id);
        }
        // Next round reaches 65535 again: it is alive, so it is skipped.
        let next = b.allocate().unwrap();
        assert_ne!(next, 65_535);
    }

    #[test]
    fn unique_ids_across_two_cameras() {
        let ids = IdAllocator::shared();
        let (mut l, mut r) = (Tracker::new(cfg(), ids.clone()), Tracker::new(cfg(), ids.clone()));
        let (mut ol, mut or) = (Vec::new(), Vec::new());
        for _ in 0..4 {
            l.update(&[det(10.0, 10.0, 0.9)], CaptureTime::now(), &mut ol);
            r.update(&[det(10.0, 10.0, 0.9)], CaptureTime::now(), &mut or);
        }
        assert_ne!(ol[0].track_id, or[0].track_id);
    }
}
