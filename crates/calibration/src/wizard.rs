//! The calibration wizard's computation: from GPS points paired with pixels to a checked
//! calibration file, its report, an overlay of the frame and a fit plot.
//!
//! Steps: every GPS point into the local East/North plane of the camera origin (WGS84, Karney);
//! the calibrated lane's centre line by total least squares through its points (lane 0); its
//! d_i = distance *along that line* from the origin's foot (the one meaning of distance the
//! product uses); s_i = projection of the pixel onto the reference line; fit polynomial and
//! inverse models of order 1 and 2 (SVD least squares); choose by leave-one-out CV. Where the
//! points span more than one lane, also the image → ground homography (normalised DLT) with
//! its own leave-one-out error, compared with the 1-D model's along the road. Refuse what would
//! make a bad calibration (too few points, duplicate s, pixels far off the line, no monotonic
//! fit).

use serde::Serialize;

use crate::fit::{self, FitResult, HomographyFit};
use v2x::geo::{geodesic_distance_m, LocalFrame};

use crate::gps::GpsPoint;
use polecam::geometry::calibration::{
    CalibrationFile, DistanceSection, GroundSection, ProvenanceSection, ReferenceLineSection, ResidualSection,
    RoadSection, FORMAT_VERSION,
};
use polecam::geometry::{ReferenceLine, RoadLine};

#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    #[error("{0}")]
    Refused(String),
    #[error("{0}")]
    Input(String),
}

pub struct WizardInput {
    pub camera: String,
    pub image_size: (u32, u32),
    pub line: Vec<(f64, f64)>,
    pub origin: (f64, f64),
    pub points: Vec<GpsPoint>,
    /// A pixel farther than this from the reference line is refused (metres of road would not
    /// map to it).
    pub max_line_offset_px: f64,
    pub inputs: Vec<String>,
    pub method: String,
    pub notes: Option<String>,
    /// The lane width (m), where known; else estimated from points in other lanes.
    pub lane_width_m: Option<f64>,
    /// The lanes of the road the pole reports (lowest, highest lane number), where they are
    /// more than those with points: a four-lane road surveyed in two lanes. Default: the lanes
    /// with points.
    pub road_lanes: Option<(i32, i32)>,
}

#[derive(Debug, Clone, Serialize)]
pub struct PointReport {
    pub line: usize,
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub u: f64,
    pub v: f64,
    pub s: f64,
    pub distance_m: f64,
    pub fitted_m: f64,
    pub residual_m: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Outcome {
    #[serde(skip)]
    pub file: CalibrationFile,
    pub chosen: FitResult,
    pub candidates: Vec<FitResult>,
    pub points: Vec<PointReport>,
    pub s_range: (f64, f64),
    /// The ground-plane homography, where the points spanned more than one lane.
    pub homography: Option<HomographyFit>,
    pub warnings: Vec<String>,
}

fn perpendicular_px(line: &ReferenceLine, u: f64, v: f64) -> f64 {
    let s = line.project(u, v);
    // Distance to the nearest point on the (extended) line.
    let pts = line.points();
    let (x, y) = if s < 0.0 {
        let (a, b) = (pts[0], pts[1]);
        let len = ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt();
        (a.0 + (b.0 - a.0) * s / len, a.1 + (b.1 - a.1) * s / len)
    } else if s > line.length() {
        let (a, b) = (pts[pts.len() - 2], pts[pts.len() - 1]);
        let len = ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt();
        let over = s - line.length();
        (b.0 + (b.0 - a.0) * over / len, b.1 + (b.1 - a.1) * over / len)
    } else {
        line.point_at(s)
    };
    ((u - x).powi(2) + (v - y).powi(2)).sqrt()
}

/// The reference line, inside the frame.
fn reference_line(input: &WizardInput) -> Result<ReferenceLine, CalibrateError> {
    let line = ReferenceLine::new(&input.line).map_err(|e| CalibrateError::Input(format!("reference line: {e}")))?;
    let (w, h) = input.image_size;
    for (i, p) in input.line.iter().enumerate() {
        if p.0 < 0.0 || p.1 < 0.0 || p.0 > w as f64 || p.1 > h as f64 {
            return Err(CalibrateError::Input(format!(
                "reference line point {} ({}, {}) lies outside the {w}x{h} frame",
                i + 1,
                p.0,
                p.1
            )));
        }
    }
    Ok(line)
}

/// A point of the calibrated lane: (point, u, v, s on the reference line, East/North).
type LanePoint = (GpsPoint, f64, f64, f64, (f64, f64));
/// Any point with a pixel: (pixel, East/North, lane).
type PixelPoint = ((f64, f64), (f64, f64), i32);

/// The points with pixels in the origin's local plane; those of the calibrated lane must lie
/// on the reference line.
fn lane_points(input: &WizardInput, line: &ReferenceLine) -> Result<(Vec<LanePoint>, Vec<PixelPoint>), CalibrateError> {
    let frame = LocalFrame::new(input.origin.0, input.origin.1);
    let mut rows = Vec::new();
    let mut all = Vec::new();
    for p in &input.points {
        let Some((u, v)) = p.pixel else { continue };
        let en = frame.to_local(p.lat_deg, p.lon_deg);
        let lane = p.lane.unwrap_or(0);
        all.push(((u, v), en, lane));
        if lane != 0 {
            continue;
        }
        let off = perpendicular_px(line, u, v);
        if off > input.max_line_offset_px {
            return Err(CalibrateError::Refused(format!(
                "point on line {} (pixel {u:.0},{v:.0}) is {off:.0} px off the reference line (limit {:.0} px): the vehicle was not on the calibrated lane (give it a `lane` column), or its pixel is wrong",
                p.line, input.max_line_offset_px
            )));
        }
        rows.push((p.clone(), u, v, line.project(u, v), en));
    }
    Ok((rows, all))
}

/// The calibrated lane's centre line on the ground (total least squares through its points),
/// oriented so that distance grows away from the camera, from 50 m behind the origin's foot
/// to 200 m beyond the farthest point.
fn lane_road_line(rows: &[LanePoint]) -> Result<RoadLine, CalibrateError> {
    let en: Vec<(f64, f64)> = rows.iter().map(|r| r.4).collect();
    let (c, mut dir) = fit::road_line_tls(&en).ok_or_else(|| {
        CalibrateError::Refused(format!(
            "{} points in the calibrated lane, all at one place: the lane's direction is unknown",
            en.len()
        ))
    })?;
    // Away from the camera: along the line, the points farther from the origin come later.
    let range = |p: (f64, f64)| p.0.hypot(p.1);
    let mean_r = en.iter().map(|p| range(*p)).sum::<f64>() / en.len() as f64;
    let corr: f64 = en.iter().map(|p| (range(*p) - mean_r) * ((p.0 - c.0) * dir.0 + (p.1 - c.1) * dir.1)).sum();
    if corr < 0.0 {
        dir = (-dir.0, -dir.1);
    }
    let along = |p: (f64, f64)| (p.0 - c.0) * dir.0 + (p.1 - c.1) * dir.1;
    let t0 = along((0.0, 0.0));
    let t_max = en.iter().map(|p| along(*p)).fold(t0, f64::max);
    let at = |t: f64| (c.0 + t * dir.0, c.1 + t * dir.1);
    RoadLine::new(&[at(t0.min(t_max) - 50.0), at(t_max + 200.0)])
        .map_err(|e| CalibrateError::Refused(format!("road line: {e}")))
}

/// The image → ground-plane homography where the points span the road (six or more, 1.5 m
/// across), else None with a warning that says why.
fn ground_homography(
    all: &[PixelPoint],
    lateral_span: f64,
    lanes: usize,
    dir0: (f64, f64),
    warnings: &mut Vec<String>,
) -> Option<HomographyFit> {
    if all.len() >= 6 && lateral_span >= 1.5 {
        let px: Vec<(f64, f64)> = all.iter().map(|a| a.0).collect();
        let en: Vec<(f64, f64)> = all.iter().map(|a| a.1).collect();
        let h = fit::fit_homography(&px, &en, dir0);
        if h.is_none() {
            warnings.push(format!("the points span {lateral_span:.1} m across the road but give no ground-plane homography (degenerate pixels?): the 1-D model is used"));
        }
        h
    } else {
        if lanes < 2 {
            warnings.push("all points lie in the calibrated lane: no ground-plane homography, so every vehicle is ranged as if in that lane; add points in a second lane (CSV column `lane`)".into());
        }
        None
    }
}

/// A warning for each gap between neighbouring points wider than 30 % of the calibrated range.
fn sparse_warnings(s: &[f64]) -> Vec<String> {
    let n = s.len();
    let span = s[n - 1] - s[0];
    s.windows(2)
        .filter(|wdw| wdw[1] - wdw[0] > 0.3 * span && n > 3)
        .map(|wdw| {
            format!(
                "sparse: no point between s = {:.0} and {:.0} ({:.0} % of the range)",
                wdw[0],
                wdw[1],
                100.0 * (wdw[1] - wdw[0]) / span
            )
        })
        .collect()
}

/// Each calibrated-lane point with its fitted distance and residual.
fn point_reports(rows: &[(GpsPoint, f64, f64, f64, f64)], residuals_m: &[f64]) -> Vec<PointReport> {
    rows.iter()
        .zip(residuals_m)
        .map(|(r, res)| PointReport {
            line: r.0.line,
            lat_deg: r.0.lat_deg,
            lon_deg: r.0.lon_deg,
            u: r.1,
            v: r.2,
            s: r.3,
            distance_m: r.4,
            fitted_m: r.4 + res,
            residual_m: *res,
        })
        .collect()
}

/// The file's `[ground]` section: the homography and the along-road range its points cover.
fn ground_section(
    h: &HomographyFit,
    all: &[PixelPoint],
    located: &[(f64, f64)],
    lanes: usize,
    lane_width_m: Option<f64>,
    road_lanes: Option<(i32, i32)>,
) -> GroundSection {
    let (lateral_min_m, lateral_max_m) = match road_band_m(all, located, lane_width_m, road_lanes) {
        Some((lo, hi)) => (Some(lo), Some(hi)),
        None => (None, None),
    };
    GroundSection {
        homography: h.h,
        w_sign: h.w_sign,
        along_min_m: located.iter().map(|l| l.0).fold(f64::INFINITY, f64::min),
        along_max_m: located.iter().map(|l| l.0).fold(f64::NEG_INFINITY, f64::max),
        points: all.len(),
        lanes,
        lateral_min_m,
        lateral_max_m,
        rmse_m: h.rmse_m,
        loo_cv_rmse_m: h.loo_rmse_m,
        loo_cv_along_rmse_m: h.loo_along_rmse_m,
    }
}

/// The calibrated road across (m): each lane's centre is the mean lateral offset of its points
/// (a declared lane without points: its number × the lane width, lane 0's centre being the road
/// line), and the road reaches half a lane width beyond the outermost two.
fn road_band_m(
    all: &[PixelPoint],
    located: &[(f64, f64)],
    lane_width_m: Option<f64>,
    road_lanes: Option<(i32, i32)>,
) -> Option<(f64, f64)> {
    let width = lane_width_m?;
    let half = width / 2.0;
    let mut by_lane: std::collections::BTreeMap<i32, (f64, usize)> = std::collections::BTreeMap::new();
    for (a, l) in all.iter().zip(located) {
        let e = by_lane.entry(a.2).or_insert((0.0, 0));
        e.0 += l.1;
        e.1 += 1;
    }
    let declared = road_lanes.map_or(vec![], |(lo, hi)| vec![lo as f64 * width, hi as f64 * width]);
    let centres = by_lane.values().map(|(sum, n)| sum / *n as f64).chain(declared);
    let lo = centres.clone().fold(f64::INFINITY, f64::min);
    let hi = centres.fold(f64::NEG_INFINITY, f64::max);
    lo.is_finite().then_some((lo - half, hi + half))
}

/// The median lane width (m) from the points of the other lanes: each one's lateral offset
/// over its lane number. None where every point is on the calibrated lane.
fn median_lane_width_m(all: &[PixelPoint], located: &[(f64, f64)]) -> Option<f64> {
    let mut w: Vec<f64> =
        all.iter().zip(located).filter(|(a, _)| a.2 != 0).map(|(a, l)| l.1.abs() / a.2.unsigned_abs() as f64).collect();
    w.sort_by(f64::total_cmp);
    (!w.is_empty()).then(|| w[w.len() / 2])
}

/// Sorts the fit's rows along the reference line and refuses too few of them, or two that
/// project to the same place (a duplicate or a point collinear in s).
fn check_fit_rows(rows: &mut [(GpsPoint, f64, f64, f64, f64)]) -> Result<(), CalibrateError> {
    let n = rows.len();
    if n < 3 {
        return Err(CalibrateError::Refused(format!(
            "{n} points with pixels; at least 3 (k + 2 for k = 1) are needed, 4 for k = 2"
        )));
    }
    rows.sort_by(|a, b| a.3.total_cmp(&b.3));
    for wdw in rows.windows(2) {
        if (wdw[1].3 - wdw[0].3).abs() < 0.5 {
            return Err(CalibrateError::Refused(format!(
                "points on lines {} and {} project to the same place on the reference line (s = {:.1}): duplicate or collinear in s",
                wdw[0].0.line, wdw[1].0.line, wdw[0].3
            )));
        }
    }
    Ok(())
}

/// Computes the calibration, or says why not.
pub fn compute(input: &WizardInput) -> Result<Outcome, CalibrateError> {
    let line = reference_line(input)?;
    let (w, h) = input.image_size;
    let (rows, all) = lane_points(input, &line)?;
    let road = lane_road_line(&rows)?;
    let mut rows: Vec<(GpsPoint, f64, f64, f64, f64)> =
        rows.into_iter().map(|(p, u, v, s, en)| (p, u, v, s, road.locate(en.0, en.1).0)).collect();
    check_fit_rows(&mut rows)?;
    let n = rows.len();
    let s: Vec<f64> = rows.iter().map(|r| r.3).collect();
    let d: Vec<f64> = rows.iter().map(|r| r.4).collect();
    let straight: Vec<f64> =
        rows.iter().map(|r| geodesic_distance_m(input.origin.0, input.origin.1, r.0.lat_deg, r.0.lon_deg)).collect();
    let candidates: Vec<FitResult> = fit::candidates(&s, &d).into_iter().filter(|c| n >= c.order + 2).collect();
    let chosen = fit::choose(&candidates).cloned().ok_or_else(|| {
        let why: Vec<String> = candidates.iter().map(|c| format!("{:?} k={}: {}", c.basis, c.order, if c.monotonic { "ok" } else { "not monotonic" })).collect();
        CalibrateError::Refused(format!("no fit grows with s over the calibrated range ({}): distances must increase along the reference line; check the line's direction (camera end first) and the pixels", why.join(", ")))
    })?;
    let s_range = (s[0], s[n - 1]);
    let mut warnings = sparse_warnings(&s);
    if n < 6 {
        warnings.push(format!("only {n} points: the LOO-CV estimate is rough"));
    }
    let (_, _, dir0) = road.locate(0.0, 0.0);
    let located: Vec<(f64, f64)> = all
        .iter()
        .map(|a| {
            let (along, lateral, _) = road.locate(a.1 .0, a.1 .1);
            (along, lateral)
        })
        .collect();
    let lateral_span = located.iter().map(|l| l.1).fold(f64::NEG_INFINITY, f64::max)
        - located.iter().map(|l| l.1).fold(f64::INFINITY, f64::min);
    let lanes: std::collections::BTreeSet<i32> = all.iter().map(|a| a.2).collect();
    let homography = ground_homography(&all, lateral_span, lanes.len(), dir0, &mut warnings);
    if let (Some(h), Some(line_loo)) = (&homography, chosen.loo_rmse_m) {
        if h.loo_along_rmse_m > 2.0 * line_loo.max(0.1) {
            warnings.push(format!("the ground-plane homography's along-road LOO error ({:.2} m) is more than twice the 1-D model's ({line_loo:.2} m): check the points of the other lanes, or set geometry.ground_model = \"line\"", h.loo_along_rmse_m));
        }
    }
    let lane_width_m = input.lane_width_m.or_else(|| median_lane_width_m(&all, &located));
    let max_straight_gap = rows.iter().zip(&straight).map(|(r, st)| (st - r.4).abs()).fold(0.0, f64::max);
    if max_straight_gap > 0.5 {
        warnings.push(format!("the calibrated lane passes the pole off-centre: straight-line and along-road distances differ by up to {max_straight_gap:.2} m; distances here are along the road"));
    }
    let points = point_reports(&rows, &chosen.residuals_m);
    let file = CalibrationFile {
        format_version: FORMAT_VERSION,
        camera: input.camera.clone(),
        image_width: w,
        image_height: h,
        reference_line: ReferenceLineSection { points: input.line.iter().map(|p| [p.0, p.1]).collect() },
        distance: DistanceSection {
            basis: chosen.basis,
            order: chosen.order,
            coefficients: chosen.coefficients.clone(),
            s_min: s_range.0,
            s_max: s_range.1,
        },
        residuals: Some(ResidualSection {
            points: n,
            rmse_m: chosen.rmse_m,
            max_abs_m: chosen.max_abs_m,
            loo_cv_rmse_m: chosen.loo_rmse_m,
        }),
        road: Some(RoadSection {
            origin_deg: [input.origin.0, input.origin.1],
            centre_line_m: road.points().iter().map(|p| [p.0, p.1]).collect(),
            lane_width_m,
        }),
        ground: homography
            .as_ref()
            .map(|h| ground_section(h, &all, &located, lanes.len(), lane_width_m, input.road_lanes)),
        provenance: Some(ProvenanceSection {
            method: input.method.clone(),
            created_utc: Some(v2x::units::rfc3339_millis(std::time::SystemTime::now())),
            inputs: input.inputs.clone(),
            notes: input.notes.clone(),
        }),
    };
    Ok(Outcome { file, chosen, candidates, points, s_range, homography, warnings })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;
    use v2x::geo::geodesic_destination;

    fn synthetic(origin: (f64, f64), n: usize) -> (Vec<(f64, f64)>, Vec<GpsPoint>) {
        // Straight line from (320, 350) up to (320, 50); d = 968 / (v - 42) (pinhole, horizon row 42).
        let line = vec![(320.0, 350.0), (320.0, 50.0)];
        let pts = (0..n)
            .map(|i| {
                let v = 350.0 - i as f64 * (280.0 / n as f64);
                let d = 968.0 / (v - 42.0);
                let (lat, lon) = geodesic_destination(origin.0, origin.1, 90.0, d);
                GpsPoint { line: i + 2, lat_deg: lat, lon_deg: lon, t_s: None, pixel: Some((321.0, v)), lane: None }
            })
            .collect();
        (line, pts)
    }

    #[test]
    fn two_lanes_give_the_ground_plane_and_distances_along_the_road() {
        // An independent pinhole 6 m up, pitched 8° down, f = 800 px, looking north from a pole
        // standing 4 m west of the calibrated lane; points in that lane and the next.
        let origin = (52.0, 10.0);
        let (f, pitch, h) = (800.0, 8f64.to_radians(), 6.0);
        let project = |e: f64, n: f64| {
            let y = h * pitch.cos() - n * pitch.sin();
            let z = h * pitch.sin() + n * pitch.cos();
            (640.0 + f * e / z, 360.0 + f * y / z)
        };
        let frame = LocalFrame::new(origin.0, origin.1);
        let mut points = Vec::new();
        for (i, n) in [14.0, 18.0, 24.0, 30.0, 40.0, 55.0, 70.0, 90.0].iter().enumerate() {
            for (lane, e) in [(0, 4.0), (-1, 7.5)] {
                let (lat, lon) = frame.to_wgs84(e, *n);
                points.push(GpsPoint {
                    line: 2 + 2 * i + (lane == -1) as usize,
                    lat_deg: lat,
                    lon_deg: lon,
                    t_s: None,
                    pixel: Some(project(e, *n)),
                    lane: Some(lane),
                });
            }
        }
        let line = vec![project(4.0, 13.0), project(4.0, 120.0)];
        let mut inp = input(line, points);
        inp.image_size = (1280, 720);
        let o = compute(&inp).unwrap();
        let g = o.file.ground.as_ref().expect("a homography from two lanes");
        assert_eq!((g.points, g.lanes), (16, 2));
        assert!(g.loo_cv_along_rmse_m < 0.05, "{g:?}");
        assert!((o.file.road.as_ref().unwrap().lane_width_m.unwrap() - 3.5).abs() < 0.01);
        // The road the points cover: lane 0 and the lane to its right (east, lateral -3.5 m),
        // each half a lane wide beyond its centre.
        let (lo, hi) = (g.lateral_min_m.unwrap(), g.lateral_max_m.unwrap());
        assert!((lo + 5.25).abs() < 0.02 && (hi - 1.75).abs() < 0.02, "{lo} {hi}");
        // Declared a four-lane road (lanes -3..0) surveyed in two: it reaches 3 lanes east.
        inp.road_lanes = Some((-3, 0));
        let g = compute(&inp).unwrap().file.ground.unwrap();
        assert!(
            (g.lateral_min_m.unwrap() + 12.25).abs() < 0.02 && (g.lateral_max_m.unwrap() - 1.75).abs() < 0.02,
            "{g:?}"
        );
        // Distances are along the lane: the point 14 m up the road reads 14 m, not the 14.56 m
        // straight line from the pole 4 m beside the lane (and the wizard says so).
        let first = o.points.iter().find(|p| p.line == 2).unwrap();
        assert!((first.distance_m - 14.0).abs() < 0.01, "{}", first.distance_m);
        assert!(o.warnings.iter().any(|w| w.contains("off-centre")), "{:?}", o.warnings);
        // The loaded calibration places a car of the other lane in it, at its own distance.
        let cal = polecam::geometry::Calibration::from_file(o.file.clone(), Path::new("t.toml")).unwrap();
        let (u, v) = project(7.5, 50.0);
        let p = cal.ground_model(0.0, false).locate(u, v).unwrap();
        assert!((p.along_m - 50.0).abs() < 0.05 && (p.lateral_m + 3.5).abs() < 0.05, "{p:?}");
    }

    fn input(line: Vec<(f64, f64)>, points: Vec<GpsPoint>) -> WizardInput {
        WizardInput {
            camera: "t".into(),
            image_size: (640, 360),
            line,
            origin: (52.0, 10.0),
            points,
            max_line_offset_px: 40.0,
            inputs: vec![],
            method: "test".into(),
            lane_width_m: None,
            road_lanes: None,
            notes: None,
        }
    }

    #[test]
    fn pinhole_points_pick_the_inverse_basis_and_refusals() {
        let (line, pts) = synthetic((52.0, 10.0), 12);
        let o = compute(&input(line.clone(), pts.clone())).unwrap();
        assert_eq!(o.chosen.basis, polecam::geometry::DistanceBasis::Inverse);
        assert!(o.chosen.rmse_m < 0.05, "{}", o.chosen.rmse_m);
        let cal = polecam::geometry::Calibration::from_file(o.file.clone(), Path::new("t.toml")).unwrap();
        let (_, d, ex) = cal.distance_at_pixel(320.0, 200.0);
        assert!((d - 968.0 / 158.0).abs() < 0.1 && !ex);
        // Too few points.
        let e = compute(&input(line.clone(), pts[..2].to_vec())).unwrap_err().to_string();
        assert!(e.contains("at least 3"), "{e}");
        // A duplicate in s.
        let mut dup = pts.clone();
        dup[3].pixel = dup[2].pixel;
        assert!(compute(&input(line.clone(), dup)).unwrap_err().to_string().contains("lines 4 and 5"));
        // A pixel far off the line.
        let mut off = pts.clone();
        off[5].pixel = Some((500.0, 300.0));
        let e = compute(&input(line.clone(), off)).unwrap_err().to_string();
        assert!(e.contains("line 7") && e.contains("off the reference line"), "{e}");
        // Line drawn the wrong way round: distances fall with s.
        let rev: Vec<(f64, f64)> = line.iter().rev().cloned().collect();
        assert!(compute(&input(rev, pts)).unwrap_err().to_string().contains("grows with s"));
    }
}
