//! Automatic pairing of a drive-by with its GPS log: the test vehicle's track and the clock
//! offset between video and GPS, found by searching offsets (coarse, then fine) for the pairing
//! whose first-order distance model fits best.

use v2x::geo::geodesic_distance_m;

use crate::auto::TrackPoints;
use crate::fit;
use crate::gps::GpsPoint;
use crate::wizard::CalibrateError;
use polecam::geometry::ReferenceLine;

/// Automatic pairing: for each candidate track and clock offset, pair every GPS fix with the
/// track's bottom-centre at the same time (linear interpolation), and keep the (track, offset)
/// whose pairs fit best. `tracks`: id → (video time s, u, v), sorted by time. `gps`: fixes with
/// `t_s`. The offset is the video time of the first fix: video time of a fix =
/// (t_fix − t_first_fix) + offset.
pub struct AutoPairing {
    pub track_id: u16,
    pub offset_s: f64,
    pub points: Vec<GpsPoint>,
    pub rmse_m: f64,
    /// Offsets whose fit is within 10 % of the best: a wide range means the drive did not pin
    /// the clock offset down (a constant-speed pass is equally consistent with shifted clocks).
    pub offset_range_s: (f64, f64),
}

/// A track's pixel at time `t`, linear between its samples (None outside them, or across a gap
/// of more than 0.5 s where the track was lost).
fn interpolate(samples: &[(f64, f64, f64)], t: f64) -> Option<(f64, f64)> {
    let i = samples.partition_point(|s| s.0 < t);
    if i == 0 || i >= samples.len() {
        return None;
    }
    let (a, b) = (samples[i - 1], samples[i]);
    if b.0 - a.0 > 0.5 {
        return None;
    }
    let f = (t - a.0) / (b.0 - a.0);
    Some((a.1 + f * (b.1 - a.1), a.2 + f * (b.2 - a.2)))
}

/// `lo`, `lo + step`, … up to the first value at or past `hi`.
fn offset_grid(lo: f64, hi: f64, step: f64) -> Vec<f64> {
    let n = ((hi - lo) / step).ceil().max(0.0) as i64;
    (0..=n).map(|k| lo + k as f64 * step).collect()
}

/// The pairing's score: the RMSE of the best monotonic first-order model. First order is exact
/// for a flat road (1/d linear in s) or a short range (d linear in s), so a wrong clock offset
/// shows up as curvature instead of being absorbed by a second-order term.
fn first_order_rmse(pts: &[GpsPoint], line: &ReferenceLine, origin: (f64, f64)) -> Option<f64> {
    let s: Vec<f64> = pts.iter().filter_map(|p| p.pixel).map(|(u, v)| line.project(u, v)).collect();
    let d: Vec<f64> = pts.iter().map(|p| geodesic_distance_m(origin.0, origin.1, p.lat_deg, p.lon_deg)).collect();
    [polecam::geometry::DistanceBasis::Polynomial, polecam::geometry::DistanceBasis::Inverse]
        .into_iter()
        .filter_map(|b| fit::fit(&s, &d, b, 1))
        .filter(|c| c.monotonic)
        .map(|c| c.rmse_m)
        .min_by(f64::total_cmp)
}

/// The test vehicle's track spans the whole drive, so it pairs with (nearly) every fix: among
/// the (track, offset, pairs, RMSE) candidates within 80 % of the best coverage, the lowest
/// RMSE wins.
fn pick_pairing(scores: &[(u16, f64, usize, f64)]) -> Option<(u16, f64, usize, f64)> {
    let top = scores.iter().map(|s| s.2).max()?;
    scores.iter().filter(|s| s.2 as f64 >= 0.8 * top as f64).min_by(|a, b| a.3.total_cmp(&b.3)).copied()
}

/// How [`auto_pair`] searches: one track or all, a given clock offset or a search widened by
/// `max_offset_s`, and the fewest pairs a fit may take.
#[derive(Debug, Clone, Copy)]
pub struct PairingSearch {
    pub only_track: Option<u16>,
    pub offset: Option<f64>,
    pub max_offset_s: f64,
    pub min_pairs: usize,
}

pub fn auto_pair(
    tracks: &TrackPoints,
    gps: &[GpsPoint],
    line: &ReferenceLine,
    origin: (f64, f64),
    search: PairingSearch,
) -> Result<AutoPairing, CalibrateError> {
    let PairingSearch { only_track, offset, max_offset_s, min_pairs } = search;
    let t_first = gps.iter().filter_map(|p| p.t_s).fold(f64::INFINITY, f64::min);
    if !t_first.is_finite() {
        return Err(CalibrateError::Input("automatic mode needs timestamps in the GPS log".into()));
    }
    // Offset = video time of the first GPS fix. Unless given, search every offset that puts
    // the fixes inside the video (widened by `max_offset_s`), coarse first, then fine.
    let (v0, v1) = tracks
        .values()
        .flat_map(|t| t.iter().map(|s| s.0))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), t| (a.min(t), b.max(t)));
    let gps_span = gps.iter().filter_map(|p| p.t_s).fold(0.0f64, |m, t| m.max(t - t_first));
    let coarse: Vec<f64> = match offset {
        Some(o) => vec![o],
        None if v0.is_finite() => offset_grid(v0 - gps_span - max_offset_s, v1 + max_offset_s, 0.25),
        None => Vec::new(),
    };
    // Pairs of one (track, offset): the fixes that fall inside the track's time span.
    let pairs = |samples: &[(f64, f64, f64)], off: f64| -> Vec<GpsPoint> {
        gps.iter()
            .filter_map(|g| {
                let t = g.t_s?;
                interpolate(samples, t - t_first + off).map(|(u, v)| GpsPoint { pixel: Some((u, v)), ..g.clone() })
            })
            .collect()
    };
    let mut scores: Vec<(u16, f64, usize, f64)> = Vec::new();
    let mut most_pairs = 0usize;
    let mut search = |ids: &[u16], offsets: &[f64], scores: &mut Vec<(u16, f64, usize, f64)>| {
        for &id in ids {
            let samples = &tracks[&id];
            for &off in offsets {
                let pts = pairs(samples, off);
                most_pairs = most_pairs.max(pts.len());
                if pts.len() >= min_pairs {
                    if let Some(r) = first_order_rmse(&pts, line, origin) {
                        scores.push((id, off, pts.len(), r));
                    }
                }
            }
        }
    };
    let mut ids: Vec<u16> = tracks
        .iter()
        .filter(|(id, t)| only_track.is_none_or(|o| o == **id) && t.len() >= min_pairs)
        .map(|(id, _)| *id)
        .collect();
    ids.sort_unstable();
    search(&ids, &coarse, &mut scores);
    let mut chosen = pick_pairing(&scores);
    if let (None, Some((id, off, _, _))) = (offset, chosen) {
        scores.retain(|s| s.0 == id);
        search(&[id], &offset_grid(off - 0.25, off + 0.25, 0.05), &mut scores);
        chosen = pick_pairing(&scores);
    }
    let best = chosen.map(|(id, off, _, rmse)| {
        let near: Vec<f64> = scores.iter().filter(|s| s.0 == id && s.3 <= rmse * 1.1 + 0.05).map(|s| s.1).collect();
        AutoPairing {
            track_id: id,
            offset_s: off,
            points: pairs(&tracks[&id], off),
            rmse_m: rmse,
            offset_range_s: (near.iter().cloned().fold(off, f64::min), near.iter().cloned().fold(off, f64::max)),
        }
    });
    best.ok_or_else(|| {
        CalibrateError::Refused(format!(
            "no track pairs with the GPS log: at most {most_pairs} fixes fell inside a track's time span (need {min_pairs}); check --clock-offset / the GPS log's time range{}",
            only_track.map_or(String::new(), |t| format!(" and that track {t} is the test vehicle"))
        ))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;
    use v2x::geo::geodesic_destination;

    #[test]
    fn automatic_pairing_finds_the_vehicle_and_the_clock_offset() {
        let origin = (52.0, 10.0);
        let line = ReferenceLine::new(&[(320.0, 350.0), (320.0, 50.0)]).unwrap();
        // The test vehicle drives away, accelerating: v(t) = 350 − 8 t − 1.5 t² (video time),
        // d = 968 / (v − 42). (At constant pixel speed a clock offset is only a shift in s,
        // which a fit absorbs: see `offset_range_s`.)
        // A distractor track drives across the frame.
        let mut tracks = HashMap::new();
        let vrow = |t: f64| 350.0 - 8.0 * t - 1.5 * t * t;
        tracks.insert(
            7u16,
            (0..120)
                .map(|i| {
                    let t = i as f64 / 10.0;
                    (t, 322.0, vrow(t))
                })
                .collect::<Vec<_>>(),
        );
        tracks.insert(
            9u16,
            (0..120)
                .map(|i| {
                    let t = i as f64 / 10.0;
                    (t, 100.0 + 30.0 * t, 200.0)
                })
                .collect::<Vec<_>>(),
        );
        // GPS at 1 Hz whose clock runs 2.3 s behind the video: fix k is at video time k + 2.3.
        let true_offset = 2.3;
        let gps: Vec<GpsPoint> = (0..8)
            .map(|k| {
                let tv = k as f64 + true_offset;
                let d = 968.0 / (vrow(tv) - 42.0);
                let (lat, lon) = geodesic_destination(origin.0, origin.1, 90.0, d);
                GpsPoint {
                    line: k + 1,
                    lat_deg: lat,
                    lon_deg: lon,
                    t_s: Some(43_200.0 + k as f64),
                    pixel: None,
                    lane: None,
                }
            })
            .collect();
        let p = auto_pair(
            &tracks,
            &gps,
            &line,
            origin,
            PairingSearch { only_track: None, offset: None, max_offset_s: 2.0, min_pairs: 5 },
        )
        .unwrap();
        assert_eq!(p.track_id, 7);
        assert!((p.offset_s - true_offset).abs() < 0.11, "offset {} range {:?}", p.offset_s, p.offset_range_s);
        assert!(p.points.len() >= 7);
        // A given offset far off leaves too few pairs: refused with the reason.
        let e = auto_pair(
            &tracks,
            &gps,
            &line,
            origin,
            PairingSearch { only_track: Some(7), offset: Some(-30.0), max_offset_s: 5.0, min_pairs: 5 },
        )
        .err()
        .unwrap()
        .to_string();
        assert!(e.contains("no track pairs"), "{e}");
    }
}
