//! Decoding the Ultralytics detection head `[1, 4 + nc, N]` (YOLOv8, YOLO11, YOLOv12): rows
//! 0..4 are cx, cy, w, h in input pixels, rows 4.. the class scores (already sigmoid-ed, no
//! objectness). Then class-aware non-maximum suppression. Buffers are kept between frames.
//!
//! With far-field tiles in the input ([`InputLayout`]), each box is mapped back through the
//! tile its centre lies in; far-field boxes cut by the crop's border are dropped (the near field
//! sees those vehicles whole), and the others win the NMS against near-field boxes of the same
//! vehicle (the far crop has the better view: native pixels instead of downscaled ones).

use v2x::road_class::RoadClass;

use super::Labels;
use crate::roi::{InputLayout, Letterbox};
use crate::types::{BBox, Detection};

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error("model output shape {0:?} is not [1, 4 + classes, anchors]")]
    Shape(Vec<i64>),
}

/// One class of the model as the decoder sees it.
#[derive(Debug, Clone, Copy)]
struct Class {
    keep: bool,
    road: Option<RoadClass>,
    label: &'static str,
}

pub struct Decoder {
    pub confidence: f32,
    pub nms_iou: f32,
    /// By class index: kept or not, and what it is.
    classes: Vec<Class>,
    /// Classes past the label table (a model with more outputs than labels) are kept.
    keep_unlabelled: bool,
    candidates: Vec<Detection>,
    /// Per candidate: from the far-field tile (preferred in the NMS).
    far: Vec<bool>,
    order: Vec<usize>,
    suppressed: Vec<bool>,
}

impl Decoder {
    /// A decoder that keeps the classes whose road class is one of `keep` (`None`: every
    /// class, as the tools that show what a model sees).
    pub fn new(confidence: f32, nms_iou: f32, labels: &Labels, keep: Option<&[RoadClass]>) -> Self {
        let classes = (0..labels.len() as u32)
            .map(|i| {
                let road = labels.road_class(i);
                let keep = match keep {
                    None => true,
                    Some(k) => road.is_some_and(|c| k.contains(&c)),
                };
                Class { keep, road, label: labels.name(i) }
            })
            .collect();
        Self {
            confidence,
            nms_iou,
            classes,
            keep_unlabelled: keep.is_none(),
            candidates: Vec::with_capacity(512),
            far: Vec::with_capacity(512),
            order: Vec::with_capacity(512),
            suppressed: Vec::with_capacity(512),
        }
    }

    fn class(&self, class: usize) -> Class {
        self.classes.get(class).copied().unwrap_or(Class { keep: self.keep_unlabelled, road: None, label: "unknown" })
    }

    /// Decodes `output` of `shape` and writes the kept detections (frame pixels, sorted by
    /// confidence, highest first) into `out`, which is cleared first.
    pub fn decode(
        &mut self,
        output: &[f32],
        shape: &[i64],
        letterbox: &Letterbox,
        out: &mut Vec<Detection>,
    ) -> Result<(), DecodeError> {
        self.decode_layout(output, shape, &InputLayout::single(*letterbox), out)
    }

    /// [`Self::decode`] for an input of the near field and any far tiles.
    pub fn decode_layout(
        &mut self,
        output: &[f32],
        shape: &[i64],
        layout: &InputLayout,
        out: &mut Vec<Detection>,
    ) -> Result<(), DecodeError> {
        out.clear();
        let (rows, n) = match shape {
            [1, rows, n] if *rows > 4 && *n > 0 && (*rows * *n) as usize == output.len() => {
                (*rows as usize, *n as usize)
            }
            _ => return Err(DecodeError::Shape(shape.to_vec())),
        };
        let nc = rows - 4;
        self.candidates.clear();
        self.far.clear();
        for j in 0..n {
            let mut best = (0usize, f32::MIN);
            for c in 0..nc {
                let s = output[(4 + c) * n + j];
                if s > best.1 {
                    best = (c, s);
                }
            }
            // Ultralytics keeps the best class per anchor (non-multi-label NMS).
            let class = self.class(best.0);
            if best.1 <= self.confidence || !class.keep {
                continue;
            }
            let (cx, cy, w, h) = (output[j], output[n + j], output[2 * n + j], output[3 * n + j]);
            let (bbox, far) = match layout.far_tiles().find(|t| t.contains_input(cx, cy)) {
                Some(t) => match t.box_to_frame(cx, cy, w, h) {
                    (_, true) => continue,
                    (b, false) => (b, true),
                },
                None if cy >= layout.near.input_h as f32 || cx >= layout.near.input_w as f32 => continue,
                None => (layout.near.box_to_frame(cx, cy, w, h), false),
            };
            if bbox.area() <= 0.0 {
                continue;
            }
            self.candidates.push(Detection {
                bbox,
                confidence: best.1,
                class_id: best.0 as u32,
                class: class.road,
                label: class.label,
            });
            self.far.push(far);
        }
        self.nms(out);
        if layout.has_far_field() {
            out.sort_by(|a, b| b.confidence.total_cmp(&a.confidence));
        }
        Ok(())
    }

    /// Class-aware greedy NMS over `self.candidates`.
    fn nms(&mut self, out: &mut Vec<Detection>) {
        let c = &self.candidates;
        self.order.clear();
        self.order.extend(0..c.len());
        let far = &self.far;
        let far_of = |i: usize| far.get(i).copied().unwrap_or(false);
        self.order.sort_by(|&a, &b| far_of(b).cmp(&far_of(a)).then(c[b].confidence.total_cmp(&c[a].confidence)));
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
    let mut d = Decoder::new(0.0, iou, &Labels::coco(), None);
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

    fn det(bbox: BBox, confidence: f32, class_id: u32) -> Detection {
        let l = Labels::coco();
        Detection { bbox, confidence, class_id, class: l.road_class(class_id), label: l.name(class_id) }
    }

    #[test]
    fn nms_is_class_aware() {
        let dets = [
            det(bbox(0.0, 0.0, 10.0, 10.0), 0.9, 2),
            det(bbox(1.0, 0.0, 11.0, 10.0), 0.8, 2), // suppressed
            det(bbox(1.0, 0.0, 11.0, 10.0), 0.7, 7), // other class: kept
            det(bbox(50.0, 50.0, 60.0, 60.0), 0.6, 2),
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
        for (j, (cx, cy, w, h, s0, s1)) in
            [(10.0, 10.0, 4.0, 4.0, 0.9, 0.1), (30.0, 30.0, 8.0, 8.0, 0.2, 0.6), (50.0, 50.0, 2.0, 2.0, 0.1, 0.2)]
                .into_iter()
                .enumerate()
        {
            for (r, v) in [cx, cy, w, h, s0, s1].into_iter().enumerate() {
                set(&mut out, r, j, v);
            }
        }
        let lb = Letterbox::new(Rect::full(64, 64), 64, 64);
        let mut d = Decoder::new(0.25, 0.45, &Labels::coco(), None);
        let mut dets = Vec::new();
        d.decode(&out, &[1, 6, 3], &lb, &mut dets).unwrap();
        assert_eq!(dets.len(), 2);
        assert_eq!((dets[0].class_id, dets[0].bbox), (0, bbox(8.0, 8.0, 12.0, 12.0)));
        assert_eq!((dets[1].class_id, dets[1].class, dets[1].label), (1, Some(RoadClass::Bicycle), "bicycle"));
        let mut only1 = Decoder::new(0.25, 0.45, &Labels::coco(), Some(&[RoadClass::Bicycle]));
        only1.decode(&out, &[1, 6, 3], &lb, &mut dets).unwrap();
        assert_eq!(dets.len(), 1);
        assert!(d.decode(&out, &[1, 6, 4], &lb, &mut dets).is_err());
    }

    /// Near and far tiles: the far box of the same car wins the NMS although its score is lower;
    /// a far box cut by the crop's border is dropped.
    #[test]
    fn far_field_boxes_are_preferred_and_cut_ones_dropped() {
        use crate::roi::{InputLayout, Rect};
        // Frame 128x64 → near 64x32 (gain 0.5); far tile = frame rect (64, 16) 32x16 at input (0, 32).
        let near = Letterbox::new(Rect::full(128, 64), 64, 32);
        let layout = InputLayout::stacked(near, &[Rect { x: 64, y: 16, width: 32, height: 16 }]);
        let n = 3;
        let mut out = vec![0f32; 5 * n];
        // 0: near box of a car at frame (72..88, 20..28) → input (36..44, 10..14), score 0.9.
        // 1: far box of the same car: frame (72..88, 20..28) → input (8..24, 36..44), score 0.6.
        // 2: far box touching the tile's left edge: dropped.
        for (j, (cx, cy, w, h, sc)) in
            [(40.0, 12.0, 8.0, 4.0, 0.9), (16.0, 40.0, 16.0, 8.0, 0.6), (3.0, 40.0, 6.0, 6.0, 0.8)]
                .into_iter()
                .enumerate()
        {
            for (r, v) in [cx, cy, w, h, sc].into_iter().enumerate() {
                out[r * n + j] = v;
            }
        }
        let mut d = Decoder::new(0.25, 0.45, &Labels::coco(), None);
        let mut dets = Vec::new();
        d.decode_layout(&out, &[1, 5, 3], &layout, &mut dets).unwrap();
        assert_eq!(dets.len(), 1, "{dets:?}");
        assert_eq!((dets[0].confidence, dets[0].bbox), (0.6, bbox(72.0, 20.0, 88.0, 28.0)));
    }
}
