//! The seed paper's KPIs, computed from the moderator's JSON log lines, plus a timeline plot.
//!
//! - run duration, distance and average speed of a chosen V2X vehicle (from its CAMs, while it
//!   moves faster than 0.5 m/s);
//! - VW ZoD time: how long that vehicle's fused object was inside the Zone of Danger;
//! - ARI STOP time: how long the robot was in DANGER (showing STOP);
//! - ARI IGG: mean inter-generation gap of the robot's own CAMs;
//! - VW IPG: mean inter-packet gap of the vehicle's CAMs as received;
//! - CPM latency: mean of receive time − CPM reference time;
//! - DENM IPG: mean gap between received DENMs.

use std::path::Path;

use anyhow::anyhow;
use serde::Serialize;

use v2x::geo::geodesic_distance_m;

use moderator::decision::State;
use moderator::log::{read_log, LogLine, RxEvent, TxEvent};
use moderator::world::ObjectKey;

#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct Kpis {
    pub run_duration_s: Option<f64>,
    pub distance_m: Option<f64>,
    pub avg_speed_mps: Option<f64>,
    pub vw_zod_time_s: Option<f64>,
    pub ari_stop_time_s: Option<f64>,
    pub ari_igg_s: Option<f64>,
    pub vw_ipg_s: Option<f64>,
    pub cpm_latency_s: Option<f64>,
    pub denm_ipg_s: Option<f64>,
}

/// The seed paper's measured values, for the side-by-side table.
pub const PAPER: [(&str, f64); 5] = [
    ("ari_igg_s", 1.10),
    ("vw_ipg_s", 0.50),
    ("cpm_latency_s", 1.30),
    ("vw_zod_time_s", 10.99),
    ("ari_stop_time_s", 12.59),
];

#[derive(Debug, Clone, Default, Serialize)]
pub struct Timeline {
    /// (t_s, along-road offset of the vehicle from the robot, m)
    pub vehicle: Vec<(f64, f64)>,
    pub zod_half_m: (f64, f64),
    pub zod_intervals: Vec<[f64; 2]>,
    pub stop_intervals: Vec<[f64; 2]>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub vehicle: Option<u32>,
    pub kpis: Kpis,
    #[serde(skip)]
    pub timeline: Timeline,
}

fn mean_gap(times: &[f64]) -> Option<f64> {
    (times.len() >= 2).then(|| (times[times.len() - 1] - times[0]) / (times.len() - 1) as f64)
}

/// Intervals [t0, t1] over which `flag` holds, from per-cycle samples.
fn intervals(samples: &[(f64, bool)]) -> Vec<[f64; 2]> {
    let mut out = Vec::new();
    let mut open: Option<f64> = None;
    for &(t, f) in samples {
        match (f, open) {
            (true, None) => open = Some(t),
            (false, Some(t0)) => {
                out.push([t0, t]);
                open = None;
            }
            _ => {}
        }
    }
    if let (Some(t0), Some(&(t, _))) = (open, samples.last()) {
        out.push([t0, t]);
    }
    out
}

/// Reads a log (JSON lines of the live loop, see [`moderator::log`]); `vehicle` = the CAM station
/// to follow (default: the one with most CAMs). Times are seconds from `t0_ms` (default: the
/// first line).
pub fn compute(path: &Path, vehicle: Option<u32>, t0_ms: Option<u64>) -> anyhow::Result<Report> {
    let lines = read_log(path)?;
    if lines.is_empty() {
        return Err(anyhow!("log {}: no lines", path.display()));
    }
    Ok(from_lines(&lines, vehicle, t0_ms))
}

/// The KPIs of parsed log lines (at least one).
pub fn from_lines(lines: &[LogLine], vehicle: Option<u32>, t0_ms: Option<u64>) -> Report {
    let t0 = t0_ms.unwrap_or_else(|| lines.first().map_or(0, |l| l.t_ms));
    let ts = |ms: u64| (ms as f64 - t0 as f64) / 1000.0;
    let rx = || lines.iter().flat_map(|l| l.rx.iter());
    let vehicle = vehicle.or_else(|| {
        let mut counts = std::collections::BTreeMap::<u32, usize>::new();
        for e in rx() {
            if let RxEvent::Cam { station, .. } = e {
                *counts.entry(*station).or_default() += 1;
            }
        }
        counts.into_iter().max_by_key(|(_, n)| *n).map(|(s, _)| s)
    });
    let mut k = Kpis::default();
    let mut tl = Timeline::default();
    if let Some(veh) = vehicle {
        // (t_rx s, lat, lon, speed) of the vehicle's CAMs as received.
        let cams: Vec<(f64, f64, f64, Option<f64>)> = rx()
            .filter_map(|e| match e {
                RxEvent::Cam { station, t_rx_ms, lat, lon, speed_mps, .. } if *station == veh => {
                    Some((ts(*t_rx_ms), lat.unwrap_or(0.0), lon.unwrap_or(0.0), *speed_mps))
                }
                _ => None,
            })
            .collect();
        let times: Vec<f64> = cams.iter().map(|c| c.0).collect();
        k.vw_ipg_s = mean_gap(&times);
        let moving = |c: &(f64, f64, f64, Option<f64>)| c.3.is_some_and(|s| s > 0.5);
        if let (Some(first), Some(last)) = (cams.iter().position(moving), cams.iter().rposition(moving)) {
            if last > first {
                let dur = cams[last].0 - cams[first].0;
                // Distance over the moving CAMs.
                let dist: f64 =
                    cams[first..=last].windows(2).map(|w| geodesic_distance_m(w[0].1, w[0].2, w[1].1, w[1].2)).sum();
                k.run_duration_s = Some(dur);
                k.distance_m = Some(dist);
                k.avg_speed_mps = (dur > 0.0).then(|| dist / dur);
            }
        }
        // ZoD occupancy and the vehicle's along-road offset, from the fused objects per cycle.
        let key = ObjectKey::V2x { station_id: veh };
        let mut inside = Vec::new();
        for l in lines {
            let t = ts(l.t_ms);
            let centre = (l.zod.start_m + l.zod.end_m) / 2.0;
            tl.zod_half_m = (l.zod.start_m - centre, l.zod.end_m - centre);
            let obj = l.objects.iter().find(|o| o.key == key);
            inside.push((t, obj.is_some_and(|o| o.inside)));
            if let Some(o) = obj {
                tl.vehicle.push((t, o.x_m - centre));
            }
        }
        tl.zod_intervals = intervals(&inside);
        k.vw_zod_time_s = Some(tl.zod_intervals.iter().map(|i| i[1] - i[0]).sum());
    }
    let stop: Vec<(f64, bool)> = lines.iter().map(|l| (ts(l.t_ms), l.state == State::Danger)).collect();
    tl.stop_intervals = intervals(&stop);
    k.ari_stop_time_s = Some(tl.stop_intervals.iter().map(|i| i[1] - i[0]).sum());
    let own_cams: Vec<f64> = lines
        .iter()
        .flat_map(|l| l.tx.iter())
        .filter_map(|e| match e {
            TxEvent::Cam { t_ms, .. } => Some(ts(*t_ms)),
            TxEvent::Denm { .. } => None,
        })
        .collect();
    k.ari_igg_s = mean_gap(&own_cams);
    let lat: Vec<f64> = rx()
        .filter_map(|e| match e {
            RxEvent::Cpm { t_rx_ms, ref_ms, .. } => Some((*t_rx_ms as f64 - *ref_ms as f64) / 1000.0),
            _ => None,
        })
        .collect();
    k.cpm_latency_s = (!lat.is_empty()).then(|| lat.iter().sum::<f64>() / lat.len() as f64);
    let denms: Vec<f64> = rx()
        .filter_map(|e| match e {
            RxEvent::Denm { t_rx_ms, .. } => Some(ts(*t_rx_ms)),
            _ => None,
        })
        .collect();
    k.denm_ipg_s = mean_gap(&denms);
    Report { vehicle, kpis: k, timeline: tl }
}

fn fmt(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| format!("{v:.2}"))
}

fn rows(k: &Kpis) -> Vec<(&'static str, &'static str, Option<f64>)> {
    vec![
        ("run_duration_s", "run duration (s)", k.run_duration_s),
        ("distance_m", "distance (m)", k.distance_m),
        ("avg_speed_mps", "average speed (m/s)", k.avg_speed_mps),
        ("vw_zod_time_s", "VW ZoD time (s)", k.vw_zod_time_s),
        ("ari_stop_time_s", "ARI STOP time (s)", k.ari_stop_time_s),
        ("ari_igg_s", "ARI CAM IGG (s)", k.ari_igg_s),
        ("vw_ipg_s", "VW CAM IPG (s)", k.vw_ipg_s),
        ("cpm_latency_s", "CPM latency (s)", k.cpm_latency_s),
        ("denm_ipg_s", "DENM IPG (s)", k.denm_ipg_s),
    ]
}

/// Markdown table with the paper's values beside ours.
pub fn markdown(k: &Kpis) -> String {
    let mut s = String::from("| KPI | measured | seed paper |\n|---|---|---|\n");
    for (key, name, v) in rows(k) {
        let paper = PAPER.iter().find(|(p, _)| *p == key).map_or("-".to_string(), |(_, v)| format!("{v:.2}"));
        s.push_str(&format!("| {name} | {} | {paper} |\n", fmt(v)));
    }
    s
}

pub fn csv(k: &Kpis) -> String {
    let mut s = String::from("kpi,value\n");
    for (key, _, v) in rows(k) {
        s.push_str(&format!("{key},{}\n", v.map_or(String::new(), |v| format!("{v:.4}"))));
    }
    s
}

/// Timeline PNG: the vehicle's along-road offset from the robot over time, the ZoD band, and
/// the STOP intervals shaded. Labels need a system font; without one the plot has none.
pub fn plot(tl: &Timeline, path: &Path) -> anyhow::Result<()> {
    use plotters::prelude::*;
    let draw = |labels: bool| -> Result<(), Box<dyn std::error::Error>> {
        let root = BitMapBackend::new(path, (1000, 500)).into_drawing_area();
        root.fill(&WHITE)?;
        let t_max = tl.vehicle.iter().map(|p| p.0).chain(tl.stop_intervals.iter().map(|i| i[1])).fold(1.0, f64::max);
        let (y_min, y_max) = tl
            .vehicle
            .iter()
            .filter(|p| p.1.is_finite())
            .fold((-60.0f64, 60.0f64), |(a, b), p| (a.min(p.1 - 5.0), b.max(p.1 + 5.0)));
        let mut builder = ChartBuilder::on(&root);
        builder.margin(15);
        if labels {
            builder
                .caption("Vehicle along-road offset from the robot; ZoD band; STOP shaded", ("sans-serif", 18))
                .x_label_area_size(35)
                .y_label_area_size(50);
        }
        let mut chart = builder.build_cartesian_2d(0.0..t_max, y_min..y_max)?;
        if labels {
            chart.configure_mesh().x_desc("time (s)").y_desc("offset (m)").draw()?;
        }
        for i in &tl.stop_intervals {
            chart.draw_series(std::iter::once(Rectangle::new(
                [(i[0], y_min), (i[1], y_max)],
                RGBColor(255, 200, 200).filled(),
            )))?;
        }
        chart.draw_series(std::iter::once(Rectangle::new(
            [(0.0, tl.zod_half_m.0), (t_max, tl.zod_half_m.1)],
            RGBColor(255, 235, 150).mix(0.6).filled(),
        )))?;
        chart.draw_series(LineSeries::new(
            tl.vehicle.iter().copied().filter(|p| p.1.is_finite()),
            BLUE.stroke_width(2),
        ))?;
        root.present()?;
        Ok(())
    };
    draw_with_fallback(path, draw)
}

/// Draws a plot with its text, or — where no font can be loaded (plotters' ttf backend on a
/// machine without fontconfig fonts) — without it: the figure without labels beats none.
pub fn draw_with_fallback(
    path: &Path,
    draw: impl Fn(bool) -> Result<(), Box<dyn std::error::Error>>,
) -> anyhow::Result<()> {
    draw(true)
        .or_else(|e| {
            tracing::warn!("plot labels unavailable ({e}); drawing without text");
            draw(false)
        })
        .map_err(|e| anyhow!("plot {}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intervals_from_samples() {
        let s = [(0.0, false), (0.1, true), (0.2, true), (0.3, false), (0.4, true)];
        assert_eq!(intervals(&s), vec![[0.1, 0.3], [0.4, 0.4]]);
        assert_eq!(mean_gap(&[0.0, 0.5, 1.0]), Some(0.5));
        assert_eq!(mean_gap(&[1.0]), None);
    }

    #[test]
    fn kpis_from_a_small_log() {
        use moderator::decision::Decision;
        use moderator::world::{FusedObject, ZoneOfDanger};
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("log.jsonl");
        let mut text = String::new();
        let zod = ZoneOfDanger { start_m: 75.0, end_m: 125.0, lateral_min_m: -30.0, lateral_max_m: 20.0 };
        for i in 0..30u64 {
            let t = 1_000_000 + i * 100;
            let x = 40.0 + i as f64 * 2.0; // 20 m/s along the road
            let inside = (75.0..=125.0).contains(&x);
            let mut rx = vec![];
            if i % 5 == 0 {
                rx.push(RxEvent::Cam {
                    station: 77,
                    t_rx_ms: t,
                    via: moderator::log::Via::Obu,
                    gdt: 0,
                    lat: Some(52.0 + i as f64 * 1e-5),
                    lon: Some(10.0),
                    speed_mps: Some(20.0),
                    heading_deg: None,
                    refused: None,
                });
                rx.push(RxEvent::Cpm {
                    station: 1,
                    t_rx_ms: t,
                    via: moderator::log::Via::Obu,
                    ref_ms: t - 120,
                    objects: 0,
                    refused: 0,
                });
            }
            let tx = if i % 10 == 0 { vec![TxEvent::Cam { t_ms: t, gdt: 0 }] } else { vec![] };
            let line = LogLine {
                t_ms: t,
                t_s: i as f64 / 10.0,
                state: if (10..20).contains(&i) { State::Danger } else { State::Safe },
                decision: Decision::Hold,
                reason: String::new(),
                merge: false,
                cpm_age_s: None,
                zod,
                objects: vec![FusedObject {
                    key: ObjectKey::V2x { station_id: 77 },
                    x_m: x,
                    v_mps: Some(20.0),
                    t_enter_s: None,
                    t_exit_s: None,
                    inside,
                    hypothesis: false,
                    conflict_direction: None,
                }],
                rx,
                tx,
                pose_fallback: None,
                horizon: None,
            };
            text.push_str(&format!("{}\n", serde_json::to_string(&line).unwrap()));
        }
        std::fs::write(&p, &text).unwrap();
        let r = compute(&p, None, None).unwrap();
        assert_eq!(r.vehicle, Some(77));
        let k = &r.kpis;
        assert!((k.vw_ipg_s.unwrap() - 0.5).abs() < 1e-9);
        assert!((k.ari_igg_s.unwrap() - 1.0).abs() < 1e-9);
        assert!((k.cpm_latency_s.unwrap() - 0.12).abs() < 1e-9);
        assert!((k.ari_stop_time_s.unwrap() - 1.0).abs() < 1e-9);
        // Inside for x in 75..125: i = 18..=42 → samples 18..29, interval 1.8..2.9 (open at end).
        assert!((k.vw_zod_time_s.unwrap() - 1.1).abs() < 1e-9, "{:?}", k.vw_zod_time_s);
        assert!((k.run_duration_s.unwrap() - 2.5).abs() < 1e-9);
        let md = markdown(k);
        assert!(md.contains("| CPM latency (s) | 0.12 | 1.30 |"), "{md}");
        plot(&r.timeline, &dir.path().join("t.png")).unwrap();
        assert!(std::fs::metadata(dir.path().join("t.png")).unwrap().len() > 1000);
        // Bad input names the line.
        std::fs::write(&p, format!("{}\nnot json\n", text.lines().next().unwrap())).unwrap();
        assert!(compute(&p, None, None).unwrap_err().to_string().contains("log.jsonl:2"));
    }
}
