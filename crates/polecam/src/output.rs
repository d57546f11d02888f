//! What a person sees of the unit: one JSON line per object and frame (written on its own
//! thread, [`ObjectsWriter`]), and annotated frames (boxes, ids, distance, speed, the reference
//! line, the ROI).

use std::io::Write;
use std::path::Path;

use opencv::core as cv_core;
use opencv::prelude::*;
use opencv::{imgcodecs, imgproc};

use anyhow::anyhow;
use crossbeam_channel::{Receiver, Sender};

use crate::geometry::Calibration;
use crate::roi::RoiConfig;
use crate::types::{BBox, RoadObject};

/// The JSON line of one object (keys as the README documents them).
pub fn object_json(o: &RoadObject) -> serde_json::Value {
    let r = |v: f64, digits: i32| {
        let f = 10f64.powi(digits);
        (v * f).round() / f
    };
    serde_json::json!({
        "camera": &*o.camera.name,
        "track_id": o.track_id,
        "class": o.class_name,
        "class_id": o.class_id,
        "road_class": o.class,
        "confidence": r(o.confidence as f64, 4),
        "bbox": [r(o.bbox.x1 as f64, 1), r(o.bbox.y1 as f64, 1), r(o.bbox.x2 as f64, 1), r(o.bbox.y2 as f64, 1)],
        "s": r(o.s, 2),
        "distance_m": r(o.distance_m, 3),
        "distance_sd_m": r(o.distance_sd_m, 3),
        "position_confidence_m": r(o.position_confidence_m(), 3),
        "contact_distance_m": r(o.contact_distance_m, 3),
        "speed_mps": o.speed_mps.map(|v| r(v, 3)),
        "speed_sd_mps": o.speed_sd_mps.map(|v| r(v, 3)),
        "moving": o.moving,
        "approaching": o.approaching,
        // The direction of travel, once known at 95 % (the CPM's polar velocity direction),
        // with the filter's signed speed and σ behind it (null before).
        "travel_speed_mps": o.travel.map(|t| r(t.speed_mps, 3)),
        "travel_speed_sd_mps": o.travel.map(|t| r(t.speed_sd_mps, 3)),
        "extrapolated": o.extrapolated,
        "reportable": o.reportable,
        "east_m": r(o.east_m, 2),
        "north_m": r(o.north_m, 2),
        "lateral_m": r(o.lateral_m, 2),
        "lane": o.lane,
        "road_heading_deg": r(o.direction.0.atan2(o.direction.1).to_degrees().rem_euclid(360.0), 2),
        "length_m": o.dimensions.length_m,
        "width_m": o.dimensions.width_m,
        "frame": o.frame,
        "t_capture_utc": v2x::units::rfc3339_millis(o.captured.utc),
    })
}

/// Writes JSON lines to a file or stdout, reusing one line buffer.
pub struct JsonLines {
    out: Box<dyn Write + Send>,
    line: Vec<u8>,
}

impl JsonLines {
    /// `-` is standard output.
    pub fn create(target: &str) -> std::io::Result<Self> {
        let out: Box<dyn Write + Send> = if target == "-" {
            Box::new(std::io::BufWriter::new(std::io::stdout()))
        } else {
            let f = std::fs::File::create(target)
                .map_err(|e| std::io::Error::new(e.kind(), format!("objects output {target}: {e}")))?;
            Box::new(std::io::BufWriter::new(f))
        };
        Ok(Self { out, line: Vec::with_capacity(512) })
    }

    pub fn write(&mut self, o: &RoadObject) -> std::io::Result<()> {
        self.line.clear();
        serde_json::to_writer(&mut self.line, &object_json(o)).map_err(std::io::Error::other)?;
        self.line.push(b'\n');
        self.out.write_all(&self.line)
    }

    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }
}

/// The JSON-lines writer on its own thread, so that a slow disk never stalls a camera path.
pub struct ObjectsWriter {
    thread: std::thread::JoinHandle<std::io::Result<()>>,
}

/// A camera path's end of the writer: filled batches go over, emptied Vecs come back for reuse.
#[derive(Clone)]
pub struct ObjectsSender {
    batches: Sender<Vec<RoadObject>>,
    recycled: Receiver<Vec<RoadObject>>,
}

/// Batches in flight between the camera paths and the writer.
const WRITER_QUEUE: usize = 256;

impl ObjectsWriter {
    /// Starts writing to `target` (`-` = stdout). The writer ends when every sender is dropped.
    pub fn spawn(target: &str) -> std::io::Result<(Self, ObjectsSender)> {
        let mut out = JsonLines::create(target)?;
        let (batches, rx) = crossbeam_channel::bounded::<Vec<RoadObject>>(WRITER_QUEUE);
        let (back, recycled) = crossbeam_channel::bounded::<Vec<RoadObject>>(WRITER_QUEUE);
        let thread = std::thread::Builder::new().name("objects-out".into()).spawn(move || -> std::io::Result<()> {
            for mut batch in rx {
                for o in &batch {
                    out.write(o)?;
                }
                batch.clear();
                let _ = back.try_send(batch);
            }
            out.flush()
        })?;
        Ok((Self { thread }, ObjectsSender { batches, recycled }))
    }

    /// Waits for the last line to be written.
    pub fn finish(self) -> anyhow::Result<()> {
        match self.thread.join() {
            Ok(r) => r.map_err(|e| anyhow!("writing objects: {e}")),
            Err(_) => Err(anyhow!("objects writer panicked")),
        }
    }
}

impl ObjectsSender {
    /// Hands a copy of this frame's objects to the writer (into a recycled Vec).
    pub fn send(&self, objects: &[RoadObject]) -> anyhow::Result<()> {
        if objects.is_empty() {
            return Ok(());
        }
        let mut batch = self.recycled.try_recv().unwrap_or_default();
        batch.clear();
        batch.extend_from_slice(objects);
        self.batches.send(batch).map_err(|_| anyhow!("objects writer stopped"))
    }
}

fn colour(class_id: u32) -> cv_core::Scalar {
    match class_id {
        0 => cv_core::Scalar::new(60.0, 200.0, 60.0, 0.0),
        1 | 3 => cv_core::Scalar::new(200.0, 200.0, 0.0, 0.0),
        5 | 7 => cv_core::Scalar::new(0.0, 140.0, 255.0, 0.0),
        _ => cv_core::Scalar::new(255.0, 80.0, 40.0, 0.0),
    }
}

fn pt(x: f64, y: f64) -> cv_core::Point {
    cv_core::Point::new(x.round() as i32, y.round() as i32)
}

/// A label's box in frame pixels: top-left corner, width, height.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LabelRect {
    pub x: i32,
    pub y: i32,
    pub w: i32,
    pub h: i32,
}

impl LabelRect {
    fn overlaps(&self, o: &LabelRect) -> bool {
        self.x < o.x + o.w && o.x < self.x + self.w && self.y < o.y + o.h && o.y < self.y + self.h
    }
}

/// Places one label per box so that no two labels overlap (greedy, widest-known first come
/// first served in the given order): just above the box, just below it, then stacked further
/// above and below in rows, shifted sideways when needed; always inside the frame. `sizes`
/// are the labels' (width, height). A label that did not land next to its box is drawn with a
/// leader line (see [`draw_overlay`]).
pub fn place_labels(boxes: &[BBox], sizes: &[(i32, i32)], frame_w: i32, frame_h: i32, out: &mut Vec<LabelRect>) {
    out.clear();
    for (b, &(w, h)) in boxes.iter().zip(sizes) {
        let (bx, top, bottom) = (b.x1.round() as i32, b.y1.round() as i32, b.y2.round() as i32);
        let clamp = |x: i32, y: i32| LabelRect {
            x: x.clamp(0, (frame_w - w).max(0)),
            y: y.clamp(0, (frame_h - h).max(0)),
            w,
            h,
        };
        let mut best = clamp(bx, top - h - 2);
        'search: for row in 0..24 {
            for shift in [0, w / 2, -(w / 2), w, -w] {
                let candidates =
                    [clamp(bx + shift, top - h - 2 - row * (h + 2)), clamp(bx + shift, bottom + 2 + row * (h + 2))];
                for c in candidates {
                    if !out.iter().any(|o| o.overlaps(&c)) {
                        best = c;
                        break 'search;
                    }
                }
            }
        }
        out.push(best);
    }
}

/// The calibrated lanes' edges (every lane edge across the calibrated road, from the plane
/// ground model mapped back into the image; lane 0's centre ± half the lane width where the file
/// predates the road's extent): where they do not sit on the road's lane markings, the
/// calibration's lateral scale is wrong, and so is every lateral position in the CPM.
fn draw_lane_edges(img: &mut cv_core::Mat, calibration: &Calibration) -> opencv::Result<()> {
    let (Some(h), Some(road), Some(ground), Some(width)) = (
        calibration.homography,
        calibration.road.as_ref(),
        calibration.file.ground.as_ref(),
        calibration.file.road.as_ref().and_then(|r| r.lane_width_m),
    ) else {
        return Ok(());
    };
    let (lo, hi) = ground.lateral_min_m.zip(ground.lateral_max_m).unwrap_or((-0.5 * width, 0.5 * width));
    let edges = ((hi - lo) / width).round().max(1.0) as usize;
    let colour = cv_core::Scalar::new(255.0, 255.0, 0.0, 0.0);
    for k in 0..=edges {
        let lateral_m = lo + (hi - lo) * k as f64 / edges as f64;
        let mut last: Option<cv_core::Point> = None;
        for i in 0..=60 {
            let along = ground.along_min_m + (ground.along_max_m - ground.along_min_m) * i as f64 / 60.0;
            let ((e, n), _) = road.point_at(along, lateral_m);
            let here = h.image_of(e, n).map(|(u, v)| pt(u, v));
            if let (Some(a), Some(b)) = (last, here) {
                imgproc::line(img, a, b, colour, 1, imgproc::LINE_AA, 0)?;
            }
            last = here;
        }
    }
    Ok(())
}

/// The text of an object's label: "±" for the 95 % interval, and "extrap." where the distance
/// lies beyond the calibrated range (extrapolated from the ground model, not interpolated
/// between calibration points).
pub fn label_of(o: &RoadObject) -> String {
    let speed = o.speed_mps.map_or("-".to_string(), |v| format!("{v:+.1}m/s"));
    format!(
        "#{} {} {:.1}\u{b1}{:.1}m{} {}",
        o.track_id,
        o.class_name,
        o.distance_m,
        o.position_confidence_m(),
        if o.extrapolated { " extrap." } else { "" },
        speed
    )
}

/// OpenCV's Hershey fonts are ASCII: "±" is measured and drawn as a "+" with a bar under it.
fn label_size(text: &str) -> opencv::Result<(i32, i32)> {
    let mut base = 0;
    let sz = imgproc::get_text_size(&text.replace('\u{b1}', "+"), LABEL_FONT, LABEL_SCALE, 1, &mut base)?;
    Ok((sz.width + 4, sz.height + base + 3))
}

fn put_label(
    img: &mut cv_core::Mat,
    text: &str,
    origin: cv_core::Point,
    colour: cv_core::Scalar,
) -> opencv::Result<()> {
    let mut x = origin.x;
    for (i, part) in text.split('\u{b1}').enumerate() {
        if i > 0 {
            let mut base = 0;
            let plus = imgproc::get_text_size("+", LABEL_FONT, LABEL_SCALE, 1, &mut base)?;
            imgproc::put_text(
                img,
                "+",
                cv_core::Point::new(x, origin.y - 1),
                LABEL_FONT,
                LABEL_SCALE,
                colour,
                1,
                imgproc::LINE_AA,
                false,
            )?;
            imgproc::line(
                img,
                cv_core::Point::new(x + 1, origin.y + 1),
                cv_core::Point::new(x + plus.width - 1, origin.y + 1),
                colour,
                1,
                imgproc::LINE_8,
                0,
            )?;
            x += plus.width;
        }
        imgproc::put_text(
            img,
            part,
            cv_core::Point::new(x, origin.y),
            LABEL_FONT,
            LABEL_SCALE,
            colour,
            1,
            imgproc::LINE_AA,
            false,
        )?;
        let mut base = 0;
        x += imgproc::get_text_size(part, LABEL_FONT, LABEL_SCALE, 1, &mut base)?.width;
    }
    Ok(())
}

const LABEL_FONT: i32 = imgproc::FONT_HERSHEY_SIMPLEX;
const LABEL_SCALE: f64 = 0.4;

/// Draws the ROI, the reference line with distance ticks and every object (box, contact point,
/// a readable label placed by [`place_labels`]) onto `img`. `labels` is scratch space.
pub fn draw_overlay(
    img: &mut cv_core::Mat,
    roi: &RoiConfig,
    calibration: &Calibration,
    objects: &[RoadObject],
    labels: &mut Vec<LabelRect>,
) -> opencv::Result<()> {
    let roi_colour = cv_core::Scalar::new(0.0, 255.0, 255.0, 0.0);
    imgproc::rectangle(
        img,
        cv_core::Rect::new(roi.x as i32, roi.y as i32, roi.width as i32, roi.height as i32),
        roi_colour,
        1,
        imgproc::LINE_8,
        0,
    )?;
    if roi.polygon.len() >= 3 {
        let poly: cv_core::Vector<cv_core::Point> = roi.polygon.iter().map(|p| pt(p[0] as f64, p[1] as f64)).collect();
        let polys: cv_core::Vector<cv_core::Vector<cv_core::Point>> = std::iter::once(poly).collect();
        imgproc::polylines(img, &polys, true, roi_colour, 1, imgproc::LINE_8, 0)?;
    }
    let line_colour = cv_core::Scalar::new(255.0, 0.0, 255.0, 0.0);
    draw_lane_edges(img, calibration)?;
    for w in calibration.line.points().windows(2) {
        imgproc::line(img, pt(w[0].0, w[0].1), pt(w[1].0, w[1].1), line_colour, 2, imgproc::LINE_AA, 0)?;
    }
    // Distance ticks every 10 m along the line, within the calibrated range.
    let mut next_tick = 10.0;
    let steps = 200;
    for i in 0..=steps {
        let s = calibration.distance.s_min
            + (calibration.distance.s_max - calibration.distance.s_min) * i as f64 / steps as f64;
        let (d, _) = calibration.distance.distance(s);
        if d >= next_tick {
            let (x, y) = calibration.line.point_at(s);
            imgproc::circle(img, pt(x, y), 3, line_colour, -1, imgproc::LINE_AA, 0)?;
            imgproc::put_text(
                img,
                &format!("{next_tick:.0}m"),
                pt(x + 5.0, y),
                LABEL_FONT,
                0.35,
                line_colour,
                1,
                imgproc::LINE_AA,
                false,
            )?;
            next_tick += 10.0;
        }
    }
    let texts: Vec<String> = objects.iter().map(label_of).collect();
    let mut sizes = Vec::with_capacity(texts.len());
    for t in &texts {
        sizes.push(label_size(t)?);
    }
    let boxes: Vec<BBox> = objects.iter().map(|o| o.bbox).collect();
    place_labels(&boxes, &sizes, img.cols(), img.rows(), labels);
    for (o, l) in objects.iter().zip(labels.iter()) {
        let c = colour(o.class_id);
        let b = &o.bbox;
        imgproc::rectangle(
            img,
            cv_core::Rect::new(b.x1 as i32, b.y1 as i32, b.width().max(1.0) as i32, b.height().max(1.0) as i32),
            c,
            2,
            imgproc::LINE_8,
            0,
        )?;
        let (u, v) = b.bottom_centre();
        imgproc::circle(img, pt(u as f64, v as f64), 3, c, -1, imgproc::LINE_AA, 0)?;
        // Next to its box (touching the top or bottom edge)? Otherwise a leader line.
        let adjacent = (l.y + l.h + 2 >= b.y1 as i32 - 1 && l.y + l.h <= b.y1 as i32 + 1)
            || (l.y >= b.y2 as i32 && l.y <= b.y2 as i32 + 3);
        if !adjacent {
            let anchor = if (l.y as f32) < b.y1 {
                pt(((b.x1 + b.x2) / 2.0) as f64, b.y1 as f64)
            } else {
                pt(((b.x1 + b.x2) / 2.0) as f64, b.y2 as f64)
            };
            imgproc::line(
                img,
                cv_core::Point::new(l.x + l.w / 2, if (l.y as f32) < b.y1 { l.y + l.h } else { l.y }),
                anchor,
                c,
                1,
                imgproc::LINE_AA,
                0,
            )?;
        }
    }
    // Labels last, over every box and leader line, so none is crossed out by a neighbour's box.
    for ((o, text), l) in objects.iter().zip(&texts).zip(labels.iter()) {
        imgproc::rectangle(
            img,
            cv_core::Rect::new(l.x, l.y, l.w, l.h),
            cv_core::Scalar::new(20.0, 20.0, 20.0, 0.0),
            -1,
            imgproc::LINE_8,
            0,
        )?;
        put_label(img, text, cv_core::Point::new(l.x + 2, l.y + l.h - 4), colour(o.class_id))?;
    }
    Ok(())
}

/// Draws the overlay onto `img` and writes it as `<dir>/<camera>_<frame:06>.jpg`.
#[allow(clippy::too_many_arguments)]
pub fn annotate_and_write(
    img: &mut cv_core::Mat,
    dir: &Path,
    camera: &str,
    frame: u64,
    roi: &RoiConfig,
    calibration: &Calibration,
    objects: &[RoadObject],
    labels: &mut Vec<LabelRect>,
) -> opencv::Result<()> {
    draw_overlay(img, roi, calibration, objects, labels)?;
    let path = dir.join(format!("{camera}_{frame:06}.jpg"));
    let params: cv_core::Vector<i32> = [imgcodecs::IMWRITE_JPEG_QUALITY, 85].into_iter().collect();
    imgcodecs::imwrite(path.as_os_str(), img, &params)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_of_a_dense_queue_never_overlap_and_stay_in_the_frame() {
        // Twelve cars queued on top of each other, each label 90 x 14 px, on a 640 x 352 frame.
        let boxes: Vec<BBox> = (0..12)
            .map(|i| BBox {
                x1: 200.0 + i as f32 * 6.0,
                y1: 150.0 + i as f32 * 3.0,
                x2: 260.0 + i as f32 * 6.0,
                y2: 190.0 + i as f32 * 3.0,
            })
            .collect();
        let sizes = vec![(90, 14); boxes.len()];
        let mut out = Vec::new();
        place_labels(&boxes, &sizes, 640, 352, &mut out);
        assert_eq!(out.len(), 12);
        for (i, a) in out.iter().enumerate() {
            assert!(a.x >= 0 && a.y >= 0 && a.x + a.w <= 640 && a.y + a.h <= 352, "{a:?} leaves the frame");
            for b in &out[i + 1..] {
                assert!(!a.overlaps(b), "{a:?} overlaps {b:?}");
            }
        }
        // A lone box gets its label right above it.
        place_labels(&boxes[..1], &sizes[..1], 640, 352, &mut out);
        assert_eq!((out[0].x, out[0].y), (200, 150 - 14 - 2));
    }
}
