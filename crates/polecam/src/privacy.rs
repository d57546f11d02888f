//! Privacy by design (GDPR art. 25; EDPB Guidelines 3/2019 on video devices, §4: masking and
//! minimisation): every image that leaves the process — the live view, annotated frames,
//! recordings — has its people and number plates pixelated first, from the detector the
//! pipeline already runs. A person's box (with a margin) and the plate band of a vehicle's box
//! (its lower half, where front and rear plates sit seen from a pole) are replaced by the
//! means of [`BLOCK_PX`]-pixel blocks on one grid anchored at the frame's corner: irreversible,
//! the detail is gone, not hidden under a reversible filter. The grid is the JPEG encoder's
//! (16 = one 4:2:0 macroblock), so a masked block is one flat macroblock in the JPEG too — no
//! compression noise brings texture back, and overlapping regions share their blocks.
//! Outside the camera's ROI — pavements, gardens, house fronts, where people are and where the
//! detector does not look — every block is pixelated: the pole shows in detail only the road
//! it watches (EDPB 3/2019 §4: limit what is filmed and shown to what the purpose needs).
//! `privacy = "off"` must be written in the config and is logged at start.

use opencv::core::{Mat, Rect};
use opencv::prelude::*;
use serde::Deserialize;
use v2x::road_class::RoadClass;

use crate::types::Detection;

/// `privacy` in the config.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Privacy {
    /// People and plate bands pixelated in every image that leaves the process (default).
    #[default]
    Mask,
    /// Images leave unmasked (a closed test site, a consented data collection).
    Off,
}

/// Side of a pixelation block (pixels of the frame), on the frame's grid: at 640×360 a face
/// 40 px high becomes two or three blocks, a plate 30 px wide two.
pub const BLOCK_PX: i32 = 16;

/// The classes the mask's own decode keeps: people, and the vehicles whose plates are masked
/// ([`RoadClass::has_plate`]).
pub const MASKED_CLASSES: [RoadClass; 6] =
    [RoadClass::Pedestrian, RoadClass::Motorcycle, RoadClass::Car, RoadClass::Van, RoadClass::Bus, RoadClass::Truck];

/// The regions [`mask`] pixelates for these detections, widened to whole blocks of the grid
/// and clipped to a `w`×`h` frame.
pub fn regions(detections: &[Detection], w: i32, h: i32, out: &mut Vec<Rect>) {
    out.clear();
    for d in detections {
        let (x1, y1, x2, y2) = (d.bbox.x1 as f64, d.bbox.y1 as f64, d.bbox.x2 as f64, d.bbox.y2 as f64);
        let (bw, bh) = (x2 - x1, y2 - y1);
        let r = if d.class == Some(RoadClass::Pedestrian) {
            // The whole person and a margin: a box drawn tight cuts the head's edge.
            (x1 - 0.1 * bw, y1 - 0.1 * bh, x2 + 0.1 * bw, y2 + 0.05 * bh)
        } else if d.class.is_some_and(RoadClass::has_plate) {
            (x1, y1 + 0.5 * bh, x2, y2 + 0.05 * bh)
        } else {
            continue;
        };
        let down = |v: f64| (v.floor() as i32).div_euclid(BLOCK_PX) * BLOCK_PX;
        let up = |v: f64| (v.ceil() as i32 + BLOCK_PX - 1).div_euclid(BLOCK_PX) * BLOCK_PX;
        let (ax, ay) = (down(r.0).clamp(0, w), down(r.1).clamp(0, h));
        let (bx, by) = (up(r.2).clamp(0, w), up(r.3).clamp(0, h));
        if bx > ax && by > ay {
            out.push(Rect::new(ax, ay, bx - ax, by - ay));
        }
    }
}

/// Pixelates, in a BGR frame in place, the regions of these detections and every block not
/// wholly inside `road` (the ROI, frame pixels; `None` = the whole frame is the road): each
/// block of the grid becomes its mean colour. Returns how many detection regions. `rects` is
/// reused.
pub fn mask(
    img: &mut Mat,
    detections: &[Detection],
    road: Option<Rect>,
    rects: &mut Vec<Rect>,
) -> opencv::Result<usize> {
    regions(detections, img.cols(), img.rows(), rects);
    let n = rects.len();
    if let Some(road) = road {
        let (w, h) = (img.cols(), img.rows());
        let inside = |x: i32, y: i32| {
            x >= road.x && y >= road.y && x + BLOCK_PX <= road.x + road.width && y + BLOCK_PX <= road.y + road.height
        };
        for by in (0..h).step_by(BLOCK_PX as usize) {
            for bx in (0..w).step_by(BLOCK_PX as usize) {
                if !inside(bx, by) {
                    rects.push(Rect::new(bx, by, BLOCK_PX.min(w - bx), BLOCK_PX.min(h - by)));
                }
            }
        }
    }
    for r in rects.iter() {
        for by in (r.y..r.y + r.height).step_by(BLOCK_PX as usize) {
            for bx in (r.x..r.x + r.width).step_by(BLOCK_PX as usize) {
                let block = Rect::new(bx, by, BLOCK_PX.min(r.x + r.width - bx), BLOCK_PX.min(r.y + r.height - by));
                let mut roi = Mat::roi_mut(img, block)?;
                let mean = opencv::core::mean(&roi, &opencv::core::no_array())?;
                roi.set_to(&mean, &opencv::core::no_array())?;
            }
        }
    }
    rects.truncate(n);
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::types::BBox;
    use opencv::core::{Scalar, CV_8UC3};

    fn det(class_id: u32, x1: f32, y1: f32, x2: f32, y2: f32) -> Detection {
        // COCO's person and car, and its traffic light (no road user).
        let (class, label) = match class_id {
            0 => (Some(RoadClass::Pedestrian), "person"),
            2 => (Some(RoadClass::Car), "car"),
            _ => (None, "traffic light"),
        };
        Detection { bbox: BBox { x1, y1, x2, y2 }, confidence: 0.9, class_id, class, label }
    }

    /// A checkerboard of 1-pixel squares inside a person's box is flattened to block means;
    /// pixels outside every region keep their values.
    #[test]
    fn people_and_plate_bands_are_pixelated_the_rest_is_untouched() {
        let mut img = Mat::new_rows_cols_with_default(120, 200, CV_8UC3, Scalar::all(0.0)).unwrap();
        for y in 0..120 {
            for x in 0..200 {
                let v = if (x + y) % 2 == 0 { 255 } else { 0 };
                *img.at_2d_mut::<opencv::core::Vec3b>(y, x).unwrap() = opencv::core::Vec3b::from([v, v, v]);
            }
        }
        let before = img.clone();
        let dets = [det(0, 20.0, 10.0, 60.0, 100.0), det(2, 100.0, 40.0, 190.0, 100.0), det(9, 0.0, 0.0, 10.0, 10.0)];
        let mut rects = Vec::new();
        assert_eq!(mask(&mut img, &dets, None, &mut rects).unwrap(), 2, "a traffic light is no one");
        let px = |m: &Mat, x: i32, y: i32| m.at_2d::<opencv::core::Vec3b>(y, x).unwrap()[0] as i32;
        // Inside the person: neighbours no longer alternate 0/255.
        assert!((px(&img, 40, 50) - px(&img, 41, 50)).abs() < 40, "{} {}", px(&img, 40, 50), px(&img, 41, 50));
        // The car's plate band (rows 70..100, widened to the grid: 64..112) is masked, its roof
        // (rows 40..63) is not.
        assert!((px(&img, 150, 90) - px(&img, 151, 90)).abs() < 40);
        assert!((px(&img, 150, 66) - px(&img, 151, 66)).abs() < 40);
        assert_eq!(px(&img, 150, 50), px(&before, 150, 50));
        assert_eq!((px(&img, 151, 50) - px(&img, 150, 50)).abs(), 255);
        // Every region is whole blocks of the frame's grid.
        assert!(rects.iter().all(|r| r.x % BLOCK_PX == 0 && r.y % BLOCK_PX == 0), "{rects:?}");
        // Outside every box: untouched.
        assert_eq!(px(&img, 5, 115), px(&before, 5, 115));
        // Outside the road (the ROI: x 96..200, y 0..64 here), nothing stays sharp.
        let mut img2 = before.clone();
        mask(&mut img2, &[], Some(Rect::new(96, 0, 104, 64)), &mut rects).unwrap();
        assert!((px(&img2, 10, 100) - px(&img2, 11, 100)).abs() < 40, "below the road");
        assert!((px(&img2, 40, 20) - px(&img2, 41, 20)).abs() < 40, "left of the road");
        assert_eq!((px(&img2, 150, 20) - px(&img2, 151, 20)).abs(), 255, "on the road");
    }
}
