//! Road region of interest: crop, resize (aspect kept) and letterbox a BGR frame straight into
//! the model's NCHW f32 RGB input, reusing every buffer across frames, and map boxes back.
//!
//! The letterbox follows the Ultralytics rule (`LetterBox` in ultralytics/data/augment.py):
//! gain r = min(W/w, H/h), resized size round(w·r) × round(h·r), padding split evenly with
//! `round(pad - 0.1)` on the top/left, padding value 114. Resizing is bilinear with pixel
//! centres at +0.5, like OpenCV's `INTER_LINEAR` (fast_image_resize `Interpolation(Bilinear)`).

use fast_image_resize::images::{TypedImage, TypedImageRef};
use fast_image_resize::pixels::U8x3;
use fast_image_resize::{FilterType, ResizeAlg, ResizeOptions, Resizer};

use serde::Deserialize;

use crate::types::BBox;
use crate::validation::Problems;

#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RoiConfig {
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
    /// Optional polygon (full-frame pixels); pixels of the rectangle outside it are blanked.
    #[serde(default)]
    pub polygon: Vec<[f32; 2]>,
}

impl RoiConfig {
    /// Checks the ROI `key` on its own (against the frame size where that is known).
    pub fn validate(&self, key: &str, problems: &mut Problems) {
        problems.require(self.width >= 32 && self.height >= 32, key, format!("{}x{}", self.width, self.height), "ROI must be at least 32x32 pixels");
        problems.require(self.polygon.is_empty() || self.polygon.len() >= 3, format!("{key}.polygon"), self.polygon.len(), "a polygon needs at least 3 points");
    }

    pub fn rect(&self) -> Rect {
        Rect { x: self.x, y: self.y, width: self.width, height: self.height }
    }
}

/// Padding grey of the Ultralytics letterbox.
pub const PAD_VALUE: u8 = 114;
/// Model stride: dynamic inputs must be multiples of it.
pub const STRIDE: u32 = 32;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RoiError {
    #[error("ROI x={x} y={y} {w}x{h} lies outside the {frame_w}x{frame_h} frame")]
    OutsideFrame { x: u32, y: u32, w: u32, h: u32, frame_w: u32, frame_h: u32 },
    #[error("frame buffer has {got} bytes, a {w}x{h} BGR frame needs {need}")]
    BufferSize { got: usize, need: usize, w: u32, h: u32 },
    #[error("resize: {0}")]
    Resize(String),
}

/// The rectangle of the frame that is fed to the model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rect {
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
}

impl Rect {
    pub fn full(width: u32, height: u32) -> Self {
        Self { x: 0, y: 0, width, height }
    }
    fn check(&self, frame_w: u32, frame_h: u32) -> Result<(), RoiError> {
        let fits = self.width > 0
            && self.height > 0
            && self.x.checked_add(self.width).is_some_and(|r| r <= frame_w)
            && self.y.checked_add(self.height).is_some_and(|b| b <= frame_h);
        if fits {
            Ok(())
        } else {
            Err(RoiError::OutsideFrame { x: self.x, y: self.y, w: self.width, h: self.height, frame_w, frame_h })
        }
    }
}

/// Forward and inverse mapping between frame pixels and model-input pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Letterbox {
    pub roi: Rect,
    pub input_w: u32,
    pub input_h: u32,
    pub gain: f32,
    pub resized_w: u32,
    pub resized_h: u32,
    pub pad_left: u32,
    pub pad_top: u32,
}

impl Letterbox {
    pub fn new(roi: Rect, input_w: u32, input_h: u32) -> Self {
        let gain = (input_w as f32 / roi.width as f32).min(input_h as f32 / roi.height as f32);
        let resized_w = ((roi.width as f32 * gain).round() as u32).clamp(1, input_w);
        let resized_h = ((roi.height as f32 * gain).round() as u32).clamp(1, input_h);
        let dw = (input_w - resized_w) as f32 / 2.0;
        let dh = (input_h - resized_h) as f32 / 2.0;
        let pad_left = (dw - 0.1).round().max(0.0) as u32;
        let pad_top = (dh - 0.1).round().max(0.0) as u32;
        Self { roi, input_w, input_h, gain, resized_w, resized_h, pad_left, pad_top }
    }

    /// Model-input pixel to frame pixel.
    pub fn to_frame(&self, x: f32, y: f32) -> (f32, f32) {
        (
            (x - self.pad_left as f32) / self.gain + self.roi.x as f32,
            (y - self.pad_top as f32) / self.gain + self.roi.y as f32,
        )
    }

    /// Frame pixel to model-input pixel.
    pub fn to_input(&self, x: f32, y: f32) -> (f32, f32) {
        (
            (x - self.roi.x as f32) * self.gain + self.pad_left as f32,
            (y - self.roi.y as f32) * self.gain + self.pad_top as f32,
        )
    }

    /// A box in input pixels (cx, cy, w, h) to frame pixels, clipped to the ROI.
    pub fn box_to_frame(&self, cx: f32, cy: f32, w: f32, h: f32) -> BBox {
        let (x1, y1) = self.to_frame(cx - w / 2.0, cy - h / 2.0);
        let (x2, y2) = self.to_frame(cx + w / 2.0, cy + h / 2.0);
        let (rx1, ry1) = (self.roi.x as f32, self.roi.y as f32);
        let (rx2, ry2) = (rx1 + self.roi.width as f32, ry1 + self.roi.height as f32);
        BBox { x1: x1.clamp(rx1, rx2), y1: y1.clamp(ry1, ry2), x2: x2.clamp(rx1, rx2), y2: y2.clamp(ry1, ry2) }
    }
}

/// The input size for an ROI: fixed by the model when it has static H/W; otherwise the ROI
/// scaled down (never up) to fit `max_w × max_h`, rounded up to the stride.
///
/// ```
/// use polecam::roi::input_size_for_roi;
/// assert_eq!(input_size_for_roi(1280, 512, 640, 640, None), (640, 256));
/// assert_eq!(input_size_for_roi(500, 260, 640, 640, None), (512, 288));
/// assert_eq!(input_size_for_roi(500, 260, 640, 640, Some((640, 640))), (640, 640));
/// ```
pub fn input_size_for_roi(roi_w: u32, roi_h: u32, max_w: u32, max_h: u32, fixed: Option<(u32, u32)>) -> (u32, u32) {
    if let Some(f) = fixed {
        return f;
    }
    let scale = (max_w as f64 / roi_w as f64).min(max_h as f64 / roi_h as f64).min(1.0);
    let up = |v: f64| (((v / STRIDE as f64).ceil() as u32) * STRIDE).max(STRIDE);
    (up(roi_w as f64 * scale).min(max_w), up(roi_h as f64 * scale).min(max_h))
}

/// Crop + resize + letterbox + normalise into a caller-visible, reused NCHW buffer.
pub struct Preprocessor {
    pub letterbox: Letterbox,
    frame_w: u32,
    frame_h: u32,
    resizer: Resizer,
    options: ResizeOptions,
    resized: Vec<u8>,
    /// Per resized pixel: keep (true) or blank with PAD_VALUE (outside the ROI polygon).
    mask: Option<Vec<bool>>,
    input: Vec<f32>,
}

impl Preprocessor {
    pub fn new(frame_w: u32, frame_h: u32, roi: Rect, polygon: &[[f32; 2]], input_w: u32, input_h: u32) -> Result<Self, RoiError> {
        roi.check(frame_w, frame_h)?;
        let letterbox = Letterbox::new(roi, input_w, input_h);
        let options = ResizeOptions::new()
            .resize_alg(ResizeAlg::Interpolation(FilterType::Bilinear))
            .crop(roi.x as f64, roi.y as f64, roi.width as f64, roi.height as f64);
        let mask = (polygon.len() >= 3).then(|| {
            let mut m = Vec::with_capacity((letterbox.resized_w * letterbox.resized_h) as usize);
            for y in 0..letterbox.resized_h {
                for x in 0..letterbox.resized_w {
                    let (fx, fy) = letterbox.to_frame(x as f32 + 0.5 + letterbox.pad_left as f32, y as f32 + 0.5 + letterbox.pad_top as f32);
                    m.push(point_in_polygon(fx, fy, polygon));
                }
            }
            m
        });
        let plane = (input_w * input_h) as usize;
        // The padding never changes: write it once; `run` only rewrites the image area.
        let input = vec![PAD_VALUE as f32 / 255.0; 3 * plane];
        Ok(Self {
            letterbox,
            frame_w,
            frame_h,
            resizer: Resizer::new(),
            options,
            resized: vec![0; (letterbox.resized_w * letterbox.resized_h * 3) as usize],
            mask,
            input,
        })
    }

    /// From a configured ROI (validated against the real frame size here).
    pub fn from_config(frame_w: u32, frame_h: u32, roi: &RoiConfig, input_w: u32, input_h: u32) -> Result<Self, RoiError> {
        Self::new(frame_w, frame_h, roi.rect(), &roi.polygon, input_w, input_h)
    }

    pub fn input_shape(&self) -> [usize; 4] {
        [1, 3, self.letterbox.input_h as usize, self.letterbox.input_w as usize]
    }

    pub fn input(&self) -> &[f32] {
        &self.input
    }

    /// Fills the model input from a continuous BGR frame of the size given at construction.
    pub fn run(&mut self, bgr: &[u8]) -> Result<(), RoiError> {
        let need = (self.frame_w * self.frame_h * 3) as usize;
        if bgr.len() != need {
            return Err(RoiError::BufferSize { got: bgr.len(), need, w: self.frame_w, h: self.frame_h });
        }
        let lb = self.letterbox;
        let src = TypedImageRef::<U8x3>::from_buffer(self.frame_w, self.frame_h, bgr).map_err(|e| RoiError::Resize(e.to_string()))?;
        let mut dst = TypedImage::<U8x3>::from_buffer(lb.resized_w, lb.resized_h, &mut self.resized)
            .map_err(|e| RoiError::Resize(e.to_string()))?;
        self.resizer.resize_typed(&src, &mut dst, &self.options).map_err(|e| RoiError::Resize(e.to_string()))?;

        let (iw, plane) = (lb.input_w as usize, (lb.input_w * lb.input_h) as usize);
        let pad = PAD_VALUE as f32 / 255.0;
        let (r_plane, rest) = self.input.split_at_mut(plane);
        let (g_plane, b_plane) = rest.split_at_mut(plane);
        let rw = lb.resized_w as usize;
        for y in 0..lb.resized_h as usize {
            let row = &self.resized[y * rw * 3..(y + 1) * rw * 3];
            let base = (y + lb.pad_top as usize) * iw + lb.pad_left as usize;
            let (r, g, b) = (&mut r_plane[base..base + rw], &mut g_plane[base..base + rw], &mut b_plane[base..base + rw]);
            match &self.mask {
                None => {
                    for (x, px) in row.chunks_exact(3).enumerate() {
                        b[x] = px[0] as f32 * (1.0 / 255.0);
                        g[x] = px[1] as f32 * (1.0 / 255.0);
                        r[x] = px[2] as f32 * (1.0 / 255.0);
                    }
                }
                Some(mask) => {
                    let m = &mask[y * rw..(y + 1) * rw];
                    for (x, px) in row.chunks_exact(3).enumerate() {
                        if m[x] {
                            b[x] = px[0] as f32 * (1.0 / 255.0);
                            g[x] = px[1] as f32 * (1.0 / 255.0);
                            r[x] = px[2] as f32 * (1.0 / 255.0);
                        } else {
                            (b[x], g[x], r[x]) = (pad, pad, pad);
                        }
                    }
                }
            }
        }
        Ok(())
    }
}

/// Even-odd rule.
pub fn point_in_polygon(x: f32, y: f32, poly: &[[f32; 2]]) -> bool {
    let mut inside = false;
    let mut j = poly.len() - 1;
    for i in 0..poly.len() {
        let (xi, yi, xj, yj) = (poly[i][0], poly[i][1], poly[j][0], poly[j][1]);
        if (yi > y) != (yj > y) && x < (xj - xi) * (y - yi) / (yj - yi) + xi {
            inside = !inside;
        }
        j = i;
    }
    inside
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn letterbox_matches_ultralytics_rule_and_inverts() {
        // zidane.jpg 1280x720 into 640x640: gain 0.5, 640x360, pad top (140 - 0.1).round() = 140.
        let lb = Letterbox::new(Rect::full(1280, 720), 640, 640);
        assert_eq!((lb.resized_w, lb.resized_h, lb.pad_left, lb.pad_top), (640, 360, 0, 140));
        // bus.jpg 810x1080: gain 0.5926, 480x640, pad left 80.
        let lb = Letterbox::new(Rect::full(810, 1080), 640, 640);
        assert_eq!((lb.resized_w, lb.resized_h, lb.pad_left, lb.pad_top), (480, 640, 80, 0));
        // ROI with offset: forward then inverse returns the pixel.
        let lb = Letterbox::new(Rect { x: 100, y: 50, width: 500, height: 260 }, 512, 288);
        for (x, y) in [(100.0, 50.0), (345.5, 177.25), (599.0, 309.0)] {
            let (ix, iy) = lb.to_input(x, y);
            let (fx, fy) = lb.to_frame(ix, iy);
            assert!((fx - x).abs() < 1e-3 && (fy - y).abs() < 1e-3, "{x},{y} -> {fx},{fy}");
        }
        let b = lb.box_to_frame(256.0, 144.0, 1000.0, 10.0);
        assert_eq!((b.x1, b.x2), (100.0, 600.0)); // clipped to the ROI
    }

    #[test]
    fn fills_input_with_rgb_and_padding() {
        // A 64x32 frame: left half blue (BGR 255,0,0), right half red (0,0,255).
        let (w, h) = (64u32, 32u32);
        let mut bgr = vec![0u8; (w * h * 3) as usize];
        for y in 0..h {
            for x in 0..w {
                let i = ((y * w + x) * 3) as usize;
                if x < 32 { bgr[i] = 255 } else { bgr[i + 2] = 255 }
            }
        }
        let mut p = Preprocessor::new(w, h, Rect::full(w, h), &[], 64, 64).unwrap();
        p.run(&bgr).unwrap();
        let plane = 64 * 64;
        let inp = p.input();
        // Row 0 is padding (image occupies rows 16..48).
        assert!((inp[0] - 114.0 / 255.0).abs() < 1e-6);
        let at = |c: usize, x: usize, y: usize| inp[c * plane + y * 64 + x];
        assert!((at(2, 5, 30) - 1.0).abs() < 1e-6 && at(0, 5, 30) < 1e-6); // blue pixel: B plane is 2
        assert!((at(0, 60, 30) - 1.0).abs() < 1e-6 && at(2, 60, 30) < 1e-6); // red pixel: R plane is 0
        // Wrong buffer size is an error, not a panic.
        assert!(matches!(p.run(&bgr[1..]), Err(RoiError::BufferSize { .. })));
        // ROI outside the frame is refused.
        assert!(Preprocessor::new(w, h, Rect { x: 40, y: 0, width: 40, height: 32 }, &[], 64, 64).is_err());
    }

    #[test]
    fn polygon_mask_blanks_outside() {
        let (w, h) = (64u32, 64u32);
        let bgr = vec![200u8; (w * h * 3) as usize];
        let tri = [[0.0, 0.0], [64.0, 0.0], [0.0, 64.0]];
        let mut p = Preprocessor::new(w, h, Rect::full(w, h), &tri, 64, 64).unwrap();
        p.run(&bgr).unwrap();
        let inp = p.input();
        assert!((inp[5 * 64 + 5] - 200.0 / 255.0).abs() < 1e-6); // inside the triangle
        assert!((inp[60 * 64 + 60] - 114.0 / 255.0).abs() < 1e-6); // outside
        assert!(point_in_polygon(1.0, 1.0, &tri) && !point_in_polygon(50.0, 50.0, &tri));
    }
}
