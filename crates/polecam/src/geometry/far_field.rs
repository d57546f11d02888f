//! Where the far field looks: native-resolution tiles placed from the ground model so that every
//! calibrated lane is seen whole from the distance at which the (downscaled) near field loses a
//! vehicle out to the reporting range.
//!
//! Why from the ground model, not around the reference line's far end: on a four-lane road the
//! other lanes' middle distances lie beside that point, not in it (a ground-truth drive-by: first
//! detection 121–133 m in the calibrated lane but a median of 54 m over all lanes, issue 30). The
//! road band `[ground] lateral_min_m..lateral_max_m` between two distances, with a vehicle up to
//! [`VEHICLE_HEIGHT_M`] standing on it, maps through the homography's inverse to an image region;
//! its bounding box, or its cut into at most [`MAX_TILES`] distance slices where that packs into
//! fewer model-input pixels, within the inference budget, is the far field.
//!
//! The near field's limit: a vehicle's smallest side ([`VEHICLE_MIN_SIDE_M`], a car's height)
//! spans `gain × px_per_m(d) × 1.5` model-input pixels at distance d; below
//! `model.far_field_min_object_px` the detector loses it (bench/RESULTS.md: YOLOv8n's recall at
//! 40–80 m is 0.32 at gain 0.5, where a car is 8–16 px high).

use super::{Calibration, GroundModel, Homography, RoadLine};
use crate::roi::{InputLayout, Letterbox, Rect, MAX_TILES, STRIDE};

/// The tallest road user the tiles must hold whole (a truck), metres above its ground point.
pub const VEHICLE_HEIGHT_M: f64 = 4.0;
/// The smallest side of a vehicle the near field must resolve (a car's height), metres.
pub const VEHICLE_MIN_SIDE_M: f64 = 1.5;
/// Context kept around the band (frame pixels above it and either side): a distant vehicle at
/// a tile's very edge loses the surroundings the detector needs (accuracy bench, scene 0, INT8:
/// recall at 80–120 m 0.28 with the far vehicles' tops 16 px under the tile's edge, 0.58 with
/// this margin).
pub const CONTEXT_PX: f64 = 32.0;

/// What the planner is given.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FarFieldRequest {
    pub frame_w: u32,
    pub frame_h: u32,
    /// The near field's scale (model-input pixels per frame pixel).
    pub near_gain: f64,
    /// The near field's input size: tiles are packed below it, at most as wide each unless the
    /// frame is narrower.
    pub near_input_w: u32,
    pub near_input_h: u32,
    /// The reporting range (m along the road).
    pub to_m: f64,
    /// Model-input pixels the far tiles may add (their padded area).
    pub budget_px: u32,
    /// The near field loses a vehicle whose smallest side is below this (model-input px).
    pub min_object_px: f64,
}

/// The tiles chosen and what they cover.
#[derive(Debug, Clone, PartialEq)]
pub struct FarFieldPlan {
    pub tiles: Vec<Rect>,
    /// The along-road range the tiles see whole (m).
    pub from_m: f64,
    pub to_m: f64,
    /// The lateral band covered (m, left positive).
    pub lateral_m: (f64, f64),
    /// Model-input pixels the tiles add to the near field's input (packed below it, padding
    /// included: what the inference pays).
    pub cost_px: u32,
}

/// The ground model's view of the road: pixels of (along, lateral) points.
struct RoadView<'a> {
    homography: &'a Homography,
    road: &'a RoadLine,
}

impl RoadView<'_> {
    fn pixel(&self, along_m: f64, lateral_m: f64) -> Option<(f64, f64)> {
        let ((e, n), _) = self.road.point_at(along_m, lateral_m);
        self.homography.image_of(e, n)
    }

    /// Frame pixels per metre across the road at `along_m` (the same depth: a pinhole camera's
    /// pixels are square, so this is also the vertical scale of an upright object there).
    fn px_per_m(&self, along_m: f64, lateral_m: f64) -> Option<f64> {
        let a = self.pixel(along_m, lateral_m - 0.5)?;
        let b = self.pixel(along_m, lateral_m + 0.5)?;
        Some((a.0 - b.0).hypot(a.1 - b.1))
    }

    /// The bounding box (frame pixels, unclamped) of the band between two distances with a
    /// vehicle of [`VEHICLE_HEIGHT_M`] standing anywhere on it.
    fn region(&self, from_m: f64, to_m: f64, lateral: (f64, f64)) -> Option<(f64, f64, f64, f64)> {
        let steps = 48;
        let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for i in 0..=steps {
            let d = from_m + (to_m - from_m) * i as f64 / steps as f64;
            for lat in [lateral.0, 0.5 * (lateral.0 + lateral.1), lateral.1] {
                let Some((u, v)) = self.pixel(d, lat) else { continue };
                let Some(ppm) = self.px_per_m(d, lat) else { continue };
                let top = v - VEHICLE_HEIGHT_M * ppm;
                // Half a vehicle's width beyond the band's edge lines (a car on the edge).
                let side = ppm;
                (x0, x1) = (x0.min(u - side), x1.max(u + side));
                (y0, y1) = (y0.min(top), y1.max(v + 2.0));
            }
        }
        (x0 < x1 && y0 < y1).then_some((x0 - CONTEXT_PX / 2.0, y0 - CONTEXT_PX, x1 + CONTEXT_PX / 2.0, y1))
    }
}

/// Rounds a region out to stride multiples and clamps it into the frame (shifting, not
/// shrinking, where it fits).
fn to_tile(r: (f64, f64, f64, f64), frame_w: u32, frame_h: u32, max_w: u32) -> Option<Rect> {
    let up = |v: f64| ((v / STRIDE as f64).ceil() as u32 * STRIDE).max(STRIDE);
    let w = up(r.2 - r.0).min(max_w).min(frame_w / STRIDE * STRIDE);
    let h = up(r.3 - r.1).min(frame_h / STRIDE * STRIDE);
    if w == 0 || h == 0 {
        return None;
    }
    let cx = 0.5 * (r.0 + r.2);
    let x = (cx - w as f64 / 2.0).round().clamp(0.0, (frame_w - w) as f64) as u32;
    // Keep the bottom (the nearest ground point) when the height is capped.
    let y = (r.3 - h as f64).round().clamp(0.0, (frame_h - h) as f64) as u32;
    Some(Rect { x, y, width: w, height: h })
}

/// The far field for a calibrated road: `None` where the ground model has no homography, or
/// the near field already resolves vehicles out to the reporting range.
pub fn plan(ground: &GroundModel, lateral_m: (f64, f64), req: &FarFieldRequest) -> Option<FarFieldPlan> {
    let GroundModel::Plane { homography, road, .. } = ground else { return None };
    let view = RoadView { homography, road };
    let centre = 0.5 * (lateral_m.0 + lateral_m.1);
    // The near field's limit: the first distance (1 m steps) where its input sees a car's
    // height below the detector's limit anywhere across the band.
    let from_m = (1..=req.to_m.floor() as i64).map(|d| d as f64).find(|&d| {
        [lateral_m.0, centre, lateral_m.1].iter().any(|&lat| {
            view.px_per_m(d, lat).is_some_and(|ppm| req.near_gain * VEHICLE_MIN_SIDE_M * ppm < req.min_object_px)
        })
    })?;
    if from_m >= req.to_m {
        return None;
    }
    let max_w = req.near_input_w.max(STRIDE);
    let near = Letterbox::new(Rect::full(req.near_input_w, req.near_input_h), req.near_input_w, req.near_input_h);
    let near_px = near.input_w * near.input_h;
    // Slices by distance, geometric (the image shrinks as 1/d): a nearer slice is shorter in
    // metres. Of 1..MAX_TILES slices the one that adds the fewest input pixels once packed
    // (two narrow tiles side by side can cost less than one wide one); if none fits the budget,
    // start farther out: the farthest vehicles are the ones only the far field sees.
    let mut start = from_m;
    while start < req.to_m {
        let mut best: Option<(u32, Vec<Rect>)> = None;
        for k in 1..=MAX_TILES {
            let ratio = (req.to_m / start).powf(1.0 / k as f64);
            // Each slice reaches 15 % nearer than its own start, so that a vehicle at the
            // boundary lies whole in one tile (boxes cut by a tile's border are dropped).
            let tiles: Option<Vec<Rect>> = (0..k)
                .map(|i| {
                    let (a, b) = (start * ratio.powi(i as i32), start * ratio.powi(i as i32 + 1));
                    view.region(a * 0.85, b, lateral_m).and_then(|r| to_tile(r, req.frame_w, req.frame_h, max_w))
                })
                .collect();
            let Some(tiles) = tiles else { continue };
            // A tile capped at the near input's width does not see the band whole.
            if tiles.iter().any(|t| t.width >= max_w && max_w < req.frame_w) {
                continue;
            }
            let layout = InputLayout::stacked(near, &tiles);
            let cost = layout.width * layout.height - near_px;
            if cost <= req.budget_px && best.as_ref().is_none_or(|(c, _)| cost < *c) {
                best = Some((cost, tiles));
            }
        }
        if let Some((cost_px, tiles)) = best {
            return Some(FarFieldPlan { tiles, from_m: start, to_m: req.to_m, lateral_m, cost_px });
        }
        start *= 1.1;
    }
    None
}

/// The far field of a calibrated camera whose near field is letterboxed as `near`: the road
/// band of its calibration ([`Calibration::road_band_m`]) out to `to_m`.
pub fn for_camera(
    calibration: &Calibration,
    ground: &GroundModel,
    near: &Letterbox,
    to_m: f64,
    budget_px: u32,
    min_object_px: f64,
) -> Option<FarFieldPlan> {
    let req = FarFieldRequest {
        frame_w: calibration.image_width,
        frame_h: calibration.image_height,
        near_gain: near.gain as f64,
        near_input_w: near.input_w,
        near_input_h: near.input_h,
        to_m,
        budget_px,
        min_object_px,
    };
    plan(ground, calibration.road_band_m(), &req)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pinhole camera 6.5 m up, looking north along a road 4 m to its east (f = 640 px,
    /// 1280x720, horizon at row 300): ground (e, n) → pixel u = 640 + 640 e / n,
    /// v = 300 + 640 · 6.5 / n; the homography is its inverse.
    fn camera_road() -> GroundModel {
        let (f, cu, h, v0) = (640.0, 640.0, 6.5, 300.0);
        // n = f h / (v − v0), e = (u − cu) h / (v − v0): (e, n, w) = H (u, v, 1).
        let homography = Homography { h: [[h, 0.0, -cu * h], [0.0, 0.0, f * h], [0.0, 1.0, -v0]], w_sign: 1.0 };
        let road = RoadLine::new(&[(4.0, 0.0), (4.0, 400.0)]).unwrap();
        GroundModel::Plane { homography, road, along_range_m: (5.0, 120.0) }
    }

    fn request() -> FarFieldRequest {
        FarFieldRequest {
            frame_w: 1280,
            frame_h: 720,
            near_gain: 0.5,
            near_input_w: 640,
            near_input_h: 256,
            to_m: 150.0,
            budget_px: 640 * 192,
            min_object_px: 14.0,
        }
    }

    #[test]
    fn the_tiles_see_every_lane_whole_from_where_the_near_field_loses_cars() {
        let g = camera_road();
        // Four lanes: the calibrated one and three to its right (east).
        let band = (-12.25, 1.75);
        let p = plan(&g, band, &request()).expect("a plan");
        // gain 0.5 × 1.5 m × 640/d px < 14 px beyond d ≈ 34 m.
        assert!((30.0..40.0).contains(&p.from_m), "{p:?}");
        assert!(p.cost_px <= 640 * 192 && !p.tiles.is_empty() && p.tiles.len() <= MAX_TILES, "{p:?}");
        // Every lane centre's ground point (and a truck's top on it) lies in some tile from
        // from_m to the reporting range.
        for lat in [0.0, -3.5, -7.0, -10.5] {
            for d in [p.from_m, 60.0, 100.0, 150.0] {
                let ((e, n), _) = g.road().point_at(d, lat);
                let (u, v) = (640.0 + 640.0 * e / n, 300.0 + 640.0 * 6.5 / n);
                let top = v - 4.0 * 640.0 / n;
                let inside = |t: &Rect, y: f64| {
                    u >= t.x as f64 && u < (t.x + t.width) as f64 && y >= t.y as f64 && y < (t.y + t.height) as f64
                };
                assert!(
                    p.tiles.iter().any(|t| inside(t, v) && inside(t, top)),
                    "lane {lat} at {d} m: ({u:.0}, {v:.0}) not in {:?}",
                    p.tiles
                );
            }
        }
        for t in &p.tiles {
            assert!(
                t.width % STRIDE == 0 && t.height % STRIDE == 0 && t.x + t.width <= 1280 && t.y + t.height <= 720,
                "{t:?}"
            );
        }
    }

    #[test]
    fn a_small_budget_starts_the_far_field_farther_out_and_a_sharp_near_field_needs_none() {
        let g = camera_road();
        let band = (-12.25, 1.75);
        let wide = plan(&g, band, &request()).unwrap();
        let small = plan(&g, band, &FarFieldRequest { budget_px: 640 * 96, ..request() }).unwrap();
        assert!(small.from_m > wide.from_m && small.cost_px <= 640 * 96, "{small:?} vs {wide:?}");
        // At native scale a car is 14 px high at 68 m: with the reporting range at 60 m nothing
        // is left for a far field.
        assert!(plan(&g, band, &FarFieldRequest { near_gain: 1.0, to_m: 60.0, ..request() }).is_none());
    }
}
