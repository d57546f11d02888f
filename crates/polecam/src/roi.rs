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
        problems.require(
            self.width >= 32 && self.height >= 32,
            key,
            format!("{}x{}", self.width, self.height),
            "ROI must be at least 32x32 pixels",
        );
        problems.require(
            self.polygon.is_empty() || self.polygon.len() >= 3,
            format!("{key}.polygon"),
            self.polygon.len(),
            "a polygon needs at least 3 points",
        );
    }

    pub fn rect(&self) -> Rect {
        Rect { x: self.x, y: self.y, width: self.width, height: self.height }
    }
}

/// `[[camera]] far_field`: a second crop at native resolution around the far end of the lane,
/// tiled into the same model input as the (downscaled) near-field ROI, so that one inference
/// call sees distant vehicles at full resolution.
#[derive(Debug, Clone, PartialEq, Default)]
pub enum FarField {
    /// No far-field crop.
    #[default]
    Off,
    /// Placed from the calibration: centred on the reference line's far end (see
    /// [`auto_far_field`]); off when the near field is not downscaled.
    Auto,
    /// This rectangle of the frame (full-frame pixels).
    Rect(Rect),
}

impl<'de> Deserialize<'de> for FarField {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw {
            Word(String),
            Rect { x: u32, y: u32, width: u32, height: u32 },
        }
        match Raw::deserialize(d)? {
            Raw::Word(w) if w == "auto" => Ok(Self::Auto),
            Raw::Word(w) if w == "off" => Ok(Self::Off),
            Raw::Word(w) => Err(serde::de::Error::custom(format!(
                "far_field = \"{w}\": give \"auto\", \"off\" or {{ x, y, width, height }}"
            ))),
            Raw::Rect { x, y, width, height } => Ok(Self::Rect(Rect { x, y, width, height })),
        }
    }
}

/// The far-field crop `auto` chooses: `width` × `height` native pixels (stride multiples) whose
/// centre column is the reference line's far end (the farthest calibrated point, where the
/// near field's downscaled vehicles get too small) and which keeps 70 % of its rows above that
/// point — distant vehicles stand above their ground point, and the rows above the horizon are
/// context the detector needs (bench/RESULTS.md: cropping at the horizon cost recall). Clamped
/// into the frame.
pub fn auto_far_field(far_end_px: (f64, f64), frame_w: u32, frame_h: u32, width: u32, height: u32) -> Rect {
    let (w, h) = (width.min(frame_w), height.min(frame_h));
    let x = (far_end_px.0 - w as f64 / 2.0).round().clamp(0.0, (frame_w - w) as f64) as u32;
    let y = (far_end_px.1 - h as f64 * 0.7).round().clamp(0.0, (frame_h - h) as f64) as u32;
    Rect { x, y, width: w, height: h }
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

/// The far-field tile: `rect` of the frame copied 1:1 into the model input at (`at_x`, `at_y`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FarTile {
    pub rect: Rect,
    pub at_x: u32,
    pub at_y: u32,
}

impl FarTile {
    /// Whether input pixel (x, y) lies in the tile.
    pub fn contains_input(&self, x: f32, y: f32) -> bool {
        x >= self.at_x as f32
            && x < (self.at_x + self.rect.width) as f32
            && y >= self.at_y as f32
            && y < (self.at_y + self.rect.height) as f32
    }

    /// A box in input pixels to frame pixels, clipped to the tile's rectangle, and whether the
    /// box touches the crop's border (cut by it: the near field sees that vehicle whole).
    pub fn box_to_frame(&self, cx: f32, cy: f32, w: f32, h: f32) -> (BBox, bool) {
        let (ox, oy) = (self.rect.x as f32 - self.at_x as f32, self.rect.y as f32 - self.at_y as f32);
        let (rx1, ry1) = (self.rect.x as f32, self.rect.y as f32);
        let (rx2, ry2) = (rx1 + self.rect.width as f32, ry1 + self.rect.height as f32);
        let (x1, y1, x2, y2) = (cx - w / 2.0 + ox, cy - h / 2.0 + oy, cx + w / 2.0 + ox, cy + h / 2.0 + oy);
        let cut = x1 <= rx1 + 1.0 || y1 <= ry1 + 1.0 || x2 >= rx2 - 1.0 || y2 >= ry2 - 1.0;
        (BBox { x1: x1.clamp(rx1, rx2), y1: y1.clamp(ry1, ry2), x2: x2.clamp(rx1, rx2), y2: y2.clamp(ry1, ry2) }, cut)
    }
}

/// At most this many far-field tiles share the model input with the near field.
pub const MAX_TILES: usize = 3;

/// Where each part of the model input comes from: the near-field letterbox in the top-left
/// `near.input_w × near.input_h`, and the far-field tiles below it (packed left to right in
/// rows); the input is `width × height` (stride multiples), padded with [`PAD_VALUE`] elsewhere.
/// Fixed-size so that it stays `Copy` and the per-frame decode allocates nothing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InputLayout {
    pub near: Letterbox,
    far: [Option<FarTile>; MAX_TILES],
    pub width: u32,
    pub height: u32,
}

impl InputLayout {
    pub fn single(near: Letterbox) -> Self {
        Self { near, far: [None; MAX_TILES], width: near.input_w, height: near.input_h }
    }

    /// The near field's letterbox with the far tiles packed below it (stride-aligned): rows
    /// as wide as the near input (or the widest tile), each tile in the first row it fits.
    /// Tiles beyond [`MAX_TILES`] are ignored.
    pub fn stacked(near: Letterbox, far: &[Rect]) -> Self {
        let up = |v: u32| v.div_ceil(STRIDE) * STRIDE;
        let row_w = near.input_w.max(far.iter().map(|r| r.width).max().unwrap_or(0));
        let mut tiles = [None; MAX_TILES];
        // (y, used width, height) of each row.
        let (mut rows, mut n_rows) = ([(0u32, 0u32, 0u32); MAX_TILES], 0usize);
        let mut bottom = up(near.input_h);
        for (slot, r) in tiles.iter_mut().zip(far) {
            let row = rows[..n_rows].iter_mut().find(|(_, used, h)| used + r.width <= row_w && r.height <= *h);
            let (at_x, at_y) = match row {
                Some(row) => {
                    let at = (row.1, row.0);
                    row.1 += up(r.width);
                    at
                }
                None => {
                    rows[n_rows] = (bottom, up(r.width), up(r.height));
                    n_rows += 1;
                    let at = (0, bottom);
                    bottom += up(r.height);
                    at
                }
            };
            *slot = Some(FarTile { rect: *r, at_x, at_y });
        }
        let width = up(row_w);
        let height = if far.is_empty() { near.input_h } else { up(bottom) };
        Self { near, far: tiles, width, height }
    }

    /// The far-field tiles.
    pub fn far_tiles(&self) -> impl Iterator<Item = &FarTile> {
        self.far.iter().flatten()
    }

    pub fn has_far_field(&self) -> bool {
        self.far[0].is_some()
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
    pub layout: InputLayout,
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
    pub fn new(
        frame_w: u32,
        frame_h: u32,
        roi: Rect,
        polygon: &[[f32; 2]],
        input_w: u32,
        input_h: u32,
    ) -> Result<Self, RoiError> {
        Self::with_far_field(frame_w, frame_h, roi, polygon, input_w, input_h, &[])
    }

    /// The near-field ROI letterboxed into `input_w × input_h`, and optionally the far-field
    /// rectangle copied 1:1 below it (one model input, one inference call).
    pub fn with_far_field(
        frame_w: u32,
        frame_h: u32,
        roi: Rect,
        polygon: &[[f32; 2]],
        input_w: u32,
        input_h: u32,
        far: &[Rect],
    ) -> Result<Self, RoiError> {
        roi.check(frame_w, frame_h)?;
        for f in far {
            f.check(frame_w, frame_h)?;
        }
        let letterbox = Letterbox::new(roi, input_w, input_h);
        let layout = if far.is_empty() { InputLayout::single(letterbox) } else { InputLayout::stacked(letterbox, far) };
        let options = ResizeOptions::new().resize_alg(ResizeAlg::Interpolation(FilterType::Bilinear)).crop(
            roi.x as f64,
            roi.y as f64,
            roi.width as f64,
            roi.height as f64,
        );
        let mask = (polygon.len() >= 3).then(|| {
            let mut m = Vec::with_capacity((letterbox.resized_w * letterbox.resized_h) as usize);
            for y in 0..letterbox.resized_h {
                for x in 0..letterbox.resized_w {
                    let (fx, fy) = letterbox.to_frame(
                        x as f32 + 0.5 + letterbox.pad_left as f32,
                        y as f32 + 0.5 + letterbox.pad_top as f32,
                    );
                    m.push(point_in_polygon(fx, fy, polygon));
                }
            }
            m
        });
        let plane = (layout.width * layout.height) as usize;
        // The padding never changes: write it once; `run` only rewrites the image areas.
        let input = vec![PAD_VALUE as f32 / 255.0; 3 * plane];
        Ok(Self {
            letterbox,
            layout,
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
    pub fn from_config(
        frame_w: u32,
        frame_h: u32,
        roi: &RoiConfig,
        input_w: u32,
        input_h: u32,
    ) -> Result<Self, RoiError> {
        Self::new(frame_w, frame_h, roi.rect(), &roi.polygon, input_w, input_h)
    }

    pub fn input_shape(&self) -> [usize; 4] {
        [1, 3, self.layout.height as usize, self.layout.width as usize]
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
        let src = TypedImageRef::<U8x3>::from_buffer(self.frame_w, self.frame_h, bgr)
            .map_err(|e| RoiError::Resize(e.to_string()))?;
        let mut dst = TypedImage::<U8x3>::from_buffer(lb.resized_w, lb.resized_h, &mut self.resized)
            .map_err(|e| RoiError::Resize(e.to_string()))?;
        self.resizer.resize_typed(&src, &mut dst, &self.options).map_err(|e| RoiError::Resize(e.to_string()))?;

        let (iw, plane) = (self.layout.width as usize, (self.layout.width * self.layout.height) as usize);
        let pad = PAD_VALUE as f32 / 255.0;
        let (r_plane, rest) = self.input.split_at_mut(plane);
        let (g_plane, b_plane) = rest.split_at_mut(plane);
        let rw = lb.resized_w as usize;
        for y in 0..lb.resized_h as usize {
            let row = &self.resized[y * rw * 3..(y + 1) * rw * 3];
            let base = (y + lb.pad_top as usize) * iw + lb.pad_left as usize;
            let (r, g, b) =
                (&mut r_plane[base..base + rw], &mut g_plane[base..base + rw], &mut b_plane[base..base + rw]);
            match &self.mask {
                None => bgr_row_to_planes(row, r, g, b),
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
        // The far-field tiles: native pixels, no resize.
        for t in self.layout.far.iter().flatten() {
            let (fw, tw) = (self.frame_w as usize, t.rect.width as usize);
            for y in 0..t.rect.height as usize {
                let src = ((t.rect.y as usize + y) * fw + t.rect.x as usize) * 3;
                let row = &bgr[src..src + tw * 3];
                let base = (t.at_y as usize + y) * iw + t.at_x as usize;
                bgr_row_to_planes(
                    row,
                    &mut r_plane[base..base + tw],
                    &mut g_plane[base..base + tw],
                    &mut b_plane[base..base + tw],
                );
            }
        }
        Ok(())
    }
}

/// One row of BGR bytes into the R, G and B planes, normalised to 0..1.
#[inline]
fn bgr_row_to_planes(row: &[u8], r: &mut [f32], g: &mut [f32], b: &mut [f32]) {
    for (x, px) in row.chunks_exact(3).enumerate() {
        b[x] = px[0] as f32 * (1.0 / 255.0);
        g[x] = px[1] as f32 * (1.0 / 255.0);
        r[x] = px[2] as f32 * (1.0 / 255.0);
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
                if x < 32 {
                    bgr[i] = 255
                } else {
                    bgr[i + 2] = 255
                }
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

    /// The far tile is a 1:1 copy of its rectangle below the near letterbox, and boxes map back
    /// through the tile their centre lies in.
    #[test]
    fn far_field_tile_is_native_and_maps_back() {
        let (w, h) = (256u32, 128u32);
        // Pixel value = x (blue) and y (red): a copy at native scale keeps them exactly.
        let mut bgr = vec![0u8; (w * h * 3) as usize];
        for y in 0..h {
            for x in 0..w {
                let i = ((y * w + x) * 3) as usize;
                (bgr[i], bgr[i + 2]) = (x as u8, y as u8);
            }
        }
        let far = Rect { x: 96, y: 16, width: 64, height: 32 };
        let mut p = Preprocessor::with_far_field(w, h, Rect::full(w, h), &[], 128, 64, &[far]).unwrap();
        assert_eq!(p.input_shape(), [1, 3, 96, 128], "near 128x64 with the 64x32 tile stacked below");
        p.run(&bgr).unwrap();
        let plane = 128 * 96;
        let at = |c: usize, x: usize, y: usize| (p.input()[c * plane + y * 128 + x] * 255.0).round() as u32;
        // Input (10, 64 + 5) is frame pixel (96 + 10, 16 + 5): B = x, R = y.
        assert_eq!((at(2, 10, 69), at(0, 10, 69)), (106, 21));
        assert_eq!(at(1, 100, 80), 114, "beside the tile: padding");
        let t = *p.layout.far_tiles().next().unwrap();
        assert!(t.contains_input(10.0, 69.0) && !t.contains_input(10.0, 40.0));
        let (b, cut) = t.box_to_frame(32.0, 80.0, 10.0, 8.0);
        assert_eq!((b.x1, b.y1, b.x2, b.y2, cut), (123.0, 28.0, 133.0, 36.0, false));
        assert!(t.box_to_frame(2.0, 80.0, 10.0, 8.0).1, "a box cut by the crop's left edge");
        // auto: centred on the far end, 70 % of the rows above it, clamped into the frame.
        assert_eq!(
            auto_far_field((640.0, 300.0), 1280, 720, 320, 160),
            Rect { x: 480, y: 188, width: 320, height: 160 }
        );
        assert_eq!(auto_far_field((1270.0, 10.0), 1280, 720, 320, 160), Rect { x: 960, y: 0, width: 320, height: 160 });
        // A far field outside the frame is refused.
        assert!(Preprocessor::with_far_field(
            w,
            h,
            Rect::full(w, h),
            &[],
            128,
            64,
            &[Rect { x: 200, y: 0, width: 64, height: 32 }]
        )
        .is_err());
    }

    #[test]
    fn far_tiles_pack_into_rows_below_the_near_field() {
        let near = Letterbox::new(Rect::full(1280, 720), 640, 384);
        let a = Rect { x: 400, y: 200, width: 384, height: 96 };
        let b = Rect { x: 500, y: 250, width: 224, height: 64 };
        let c = Rect { x: 0, y: 0, width: 512, height: 128 };
        let l = InputLayout::stacked(near, &[a, b, c]);
        let at: Vec<(u32, u32)> = l.far_tiles().map(|t| (t.at_x, t.at_y)).collect();
        // b fits beside a (384 + 224 <= 640, not taller); c opens a second row.
        assert_eq!(at, vec![(0, 384), (384, 384), (0, 480)]);
        assert_eq!((l.width, l.height), (640, 608));
        assert!(InputLayout::single(near).far_tiles().next().is_none());
    }

    #[test]
    fn far_field_config_words_and_rect() {
        #[derive(Deserialize)]
        struct C {
            far_field: FarField,
        }
        let p = |t: &str| toml::from_str::<C>(t).map(|c| c.far_field);
        assert_eq!(p("far_field = \"auto\"").unwrap(), FarField::Auto);
        assert_eq!(p("far_field = \"off\"").unwrap(), FarField::Off);
        assert_eq!(
            p("far_field = { x = 1, y = 2, width = 64, height = 32 }").unwrap(),
            FarField::Rect(Rect { x: 1, y: 2, width: 64, height: 32 })
        );
        assert!(p("far_field = \"far\"").unwrap_err().to_string().contains("auto"));
    }
}
