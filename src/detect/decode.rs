//! Decoding the Ultralytics detection head `[1, 4 + nc, N]` (YOLOv8, YOLO11, YOLOv12): rows
//! 0..4 are cx, cy, w, h in input pixels, rows 4.. the class scores (already sigmoid-ed, no
//! objectness). Then class-aware non-maximum suppression. Buffers are kept between frames.

use crate::roi::Letterbox;
use crate::types::{BBox, Detection};

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error("model output shape {0:?} is not [1, 4 + classes, anchors]")]
    Shape(Vec<i64>),
}

pub struct Decoder {
    pub confidence: f32,
    pub nms_iou: f32,
    /// Class ids to keep; empty = all.
    keep: Vec<bool>,
    candidates: Vec<Detection>,
    order: Vec<usize>,
    suppressed: Vec<bool>,
}

impl Decoder {
    pub fn new(confidence: f32, nms_iou: f32, classes: &[u32]) -> Self {
        let mut keep = vec![classes.is_empty(); 80];
        for &c in classes {
            if (c as usize) >= keep.len() {
                keep.resize(c as usize + 1, false);
            }
            keep[c as usize] = true;
        }
        Self { confidence, nms_iou, keep, candidates: Vec::with_capacity(512), order: Vec::with_capacity(512), suppressed: Vec::with_capacity(512) }
    }

    fn keeps(&self, class: usize) -> bool {
        self.keep.get(class).copied().unwrap_or(self.keep.iter().all(|&k| k))
    }

    /// Decodes `output` of `shape` and writes the kept detections (frame pixels, sorted by
    /// confidence, highest first) into `out`, which is cleared first.
    pub fn decode(&mut self, output: &[f32], shape: &[i64], letterbox: &Letterbox, out: &mut Vec<Detection>) -> Result<(), DecodeError> {
        out.clear();
        let (rows, n) = match shape {
            [1, rows, n] if *rows > 4 && *n > 0 && (*rows * *n) as usize == output.len() => (*rows as usize, *n as usize),
            _ => return Err(DecodeError::Shape(shape.to_vec())),
        };
        let nc = rows - 4;
        self.candidates.clear();
        for j in 0..n {
            let mut best = (0usize, f32::MIN);
            for c in 0..nc {
                let s = output[(4 + c) * n + j];
                if s > best.1 {
                    best = (c, s);
                }
            }
            // Ultralytics keeps the best class per anchor (non-multi-label NMS).
            if best.1 <= self.confidence || !self.keeps(best.0) {
                continue;
            }
            let (cx, cy, w, h) = (output[j], output[n + j], output[2 * n + j], output[3 * n + j]);
            let bbox = letterbox.box_to_frame(cx, cy, w, h);
            if bbox.area() <= 0.0 {
                continue;
            }
            self.candidates.push(Detection { bbox, confidence: best.1, class_id: best.0 as u32 });
        }
        self.nms(out);
        Ok(())
    }

    /// Class-aware greedy NMS over `self.candidates`.
    fn nms(&mut self, out: &mut Vec<Detection>) {
        let c = &self.candidates;
        self.order.clear();
        self.order.extend(0..c.len());
        self.order.sort_by(|&a, &b| c[b].confidence.total_cmp(&c[a].confidence));
        self.suppressed.clear();
        self.suppressed.resize(c.len(), false);
        for (rank, &i) in self.order.iter().enumerate() {
            if self.suppressed[i] {
                continue;
            }
            out.push(c[i]);
            for &j in &self.order[rank + 1..] {
                if !self.suppressed[j] && c[j].class_id == c[i].class_id && c[i].bbox.iou(&c[j].bbox) > self.nms_iou {
                    self.suppressed[j] = true;
                }
            }
        }
    }
}

/// NMS on a plain list (for tests and tools).
pub fn nms(dets: &[Detection], iou: f32) -> Vec<Detection> {
    let mut d = Decoder::new(0.0, iou, &[]);
    d.candidates.extend_from_slice(dets);
    let mut out = Vec::new();
    d.nms(&mut out);
    out
}

/// A helper for tests and tools: box from corners.
pub fn bbox(x1: f32, y1: f32, x2: f32, y2: f32) -> BBox {
    BBox { x1, y1, x2, y2 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::roi::{Letterbox, Rect};

    #[test]
    fn nms_is_class_aware() {
        let dets = [
            Detection { bbox: bbox(0.0, 0.0, 10.0, 10.0), confidence: 0.9, class_id: 2 },
            Detection { bbox: bbox(1.0, 0.0, 11.0, 10.0), confidence: 0.8, class_id: 2 }, // suppressed
            Detection { bbox: bbox(1.0, 0.0, 11.0, 10.0), confidence: 0.7, class_id: 7 }, // other class: kept
            Detection { bbox: bbox(50.0, 50.0, 60.0, 60.0), confidence: 0.6, class_id: 2 },
        ];
        let kept = nms(&dets, 0.45);
        let conf: Vec<f32> = kept.iter().map(|d| d.confidence).collect();
        assert_eq!(conf, vec![0.9, 0.7, 0.6]);
    }

    #[test]
    fn decodes_layout_threshold_and_filter() {
        // 2 classes, 3 anchors, identity letterbox (input = frame).
        let n = 3;
        let mut out = vec![0f32; 6 * n];
        let set = |o: &mut Vec<f32>, row: usize, j: usize, v: f32| o[row * n + j] = v;
        for (j, (cx, cy, w, h, s0, s1)) in [(10.0, 10.0, 4.0, 4.0, 0.9, 0.1), (30.0, 30.0, 8.0, 8.0, 0.2, 0.6), (50.0, 50.0, 2.0, 2.0, 0.1, 0.2)].into_iter().enumerate() {
            for (r, v) in [cx, cy, w, h, s0, s1].into_iter().enumerate() {
                set(&mut out, r, j, v);
            }
        }
        let lb = Letterbox::new(Rect::full(64, 64), 64, 64);
        let mut d = Decoder::new(0.25, 0.45, &[]);
        let mut dets = Vec::new();
        d.decode(&out, &[1, 6, 3], &lb, &mut dets).unwrap();
        assert_eq!(dets.len(), 2);
        assert_eq!((dets[0].class_id, dets[0].bbox), (0, bbox(8.0, 8.0, 12.0, 12.0)));
        assert_eq!(dets[1].class_id, 1);
        let mut only1 = Decoder::new(0.25, 0.45, &[1]);
        only1.decode(&out, &[1, 6, 3], &lb, &mut dets).unwrap();
        assert_eq!(dets.len(), 1);
        assert!(d.decode(&out, &[1, 6, 4], &lb, &mut dets).is_err());
    }
}
