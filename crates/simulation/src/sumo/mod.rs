//! `moderator sumo`: what the robot does to traffic, in a closed loop with Eclipse SUMO.
//!
//! From the robot's own map ([`network`]) SUMO gets the site: the main road both ways, the side
//! road joining it at the gate, the speed limit, the wall (the side-road driver's visibility
//! distance), and Poisson demand per direction. Every 100 ms step ([`run`], over [`traci`]):
//! connected main-road cars send CAMs (the real encoder), the pole's two cameras see the
//! main-road cars inside their range with the campaign's error model — the accuracy bench's
//! measured errors — and it sends CPMs at 5 Hz (the real encoder) over a link with the chain's
//! measured latency; the moderator's real decision core decides; its STOP is the side road's
//! red and its PASS its green. The same seeds run twice more without the robot: side-road
//! drivers merging by their own sight (SUMO's junction model, the wall's visibility), and a
//! fixed-time signal. A fourth run, a gate that always shows PASS, is the measurement's own
//! check: it must show the conflicts and collisions an unsafe gate causes.
//!
//! Measured per demand level: SUMO's surrogate-safety device (SSM: TTC, PET) on every merge
//! (for the robot, every merge it let through on PASS), SUMO's collision detection, SUMO's
//! waiting time of every side-road vehicle, throughput, interventions and STOP share while a
//! merge was asked for, and the campaign's false STOP share against SUMO's trajectories. A
//! fifth run per seed is the clairvoyant gate ([`Gate::Clairvoyant`]): the merging user's wait
//! no perception can beat, the figure the robot's wait is judged against.

pub mod network;
pub mod run;
pub mod traci;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use anyhow::Context;
use serde::Serialize;

use moderator::config::RobotConfig;
pub use run::{Gate, RunResult, RunSpec};

/// What `moderator sumo` runs (the report carries it as it ran).
#[derive(Debug, Clone, Serialize)]
pub struct SumoOptions {
    /// Main-road demand levels, vehicles per hour in each direction.
    pub demands_veh_h: Vec<f64>,
    pub seeds: u64,
    pub first_seed: u64,
    pub duration_s: f64,
    pub side_veh_h: f64,
    pub connected_share: f64,
    pub ignore_share: f64,
    /// How far before the line a side-road driver sees the main road (the wall), m.
    pub visibility_m: f64,
    #[serde(skip)]
    pub threads: usize,
    /// Write each robot run's decision log.
    #[serde(skip)]
    pub log: bool,
    /// The site's learned speeds the robot starts from (`--speed-cap-state`): where it came
    /// from, and its content.
    pub speed_cap_state: Option<String>,
    #[serde(skip)]
    pub speed_cap: Option<moderator::speed_cap::SpeedCapState>,
}

/// One gate's figures at one demand level, over all seeds.
#[derive(Debug, Clone, Default, Serialize)]
pub struct GateFigures {
    /// Runs (seeds) that finished; a run SUMO could not finish is in `failed_runs`.
    pub runs: usize,
    pub merges: u32,
    /// SSM conflicts (TTC < 1.5 s or PET < 1.0 s) of merged side-road vehicles; for the robot,
    /// of those it let through on PASS.
    pub conflicts_on_pass: u32,
    pub collisions: u32,
    pub wait_mean_s: Option<f64>,
    pub wait_p95_s: Option<f64>,
    pub side_throughput_veh_h: f64,
    /// The side road's demand served: merges over the side-road vehicles that entered it
    /// (those still queued at the end count as not served).
    pub side_demand_served: Option<f64>,
    pub interventions_per_h: f64,
    pub stop_share: Option<f64>,
    pub false_stop_share: Option<f64>,
}

impl GateFigures {
    fn of(runs: &[RunResult]) -> Self {
        let mut waits: Vec<f64> = runs.iter().flat_map(|r| r.waits_s.iter().copied()).collect();
        waits.sort_by(f64::total_cmp);
        let hours: f64 = runs.iter().map(|r| r.duration_s).sum::<f64>() / 3600.0;
        let sum = |f: fn(&RunResult) -> f64| runs.iter().map(f).sum::<f64>();
        let (stop, request, false_stop) = (sum(|r| r.stop_s), sum(|r| r.request_s), sum(|r| r.false_stop_s));
        Self {
            runs: runs.len(),
            merges: runs.iter().map(|r| r.merges).sum(),
            conflicts_on_pass: runs.iter().map(|r| r.conflicts).sum(),
            collisions: runs.iter().map(|r| r.collisions).sum(),
            wait_mean_s: (!waits.is_empty()).then(|| waits.iter().sum::<f64>() / waits.len() as f64),
            wait_p95_s: (!waits.is_empty())
                .then(|| waits[((waits.len() as f64 * 0.95).ceil() as usize).clamp(1, waits.len()) - 1]),
            side_throughput_veh_h: runs.iter().map(|r| r.merges).sum::<u32>() as f64 / hours.max(1e-9),
            side_demand_served: (sum(|r| r.side_departed as f64) > 0.0)
                .then(|| runs.iter().map(|r| r.merges).sum::<u32>() as f64 / sum(|r| r.side_departed as f64)),
            interventions_per_h: runs.iter().map(|r| r.interventions).sum::<u32>() as f64 / hours.max(1e-9),
            stop_share: (request > 0.0).then(|| stop / request),
            false_stop_share: (stop > 0.0).then(|| false_stop / stop),
        }
    }
}

/// A run SUMO did not finish.
#[derive(Debug, Clone, Serialize)]
pub struct FailedRun {
    pub run: RunSpec,
    pub error: String,
}

/// One demand level: the robot's figures, and both baselines' on the same seeds.
#[derive(Debug, Clone, Serialize)]
pub struct DemandRow {
    pub demand_veh_h: f64,
    #[serde(flatten)]
    pub robot: GateFigures,
    pub baseline_no_robot: GateFigures,
    pub baseline_signal: GateFigures,
    /// The clairvoyant gate ([`Gate::Clairvoyant`]): the wait no perception can beat.
    pub baseline_clairvoyant: GateFigures,
    /// A gate that always shows PASS (the measurement's own check, not a baseline).
    pub never_stop: GateFigures,
}

#[derive(Debug, Clone, Serialize)]
pub struct SumoReport {
    pub site: String,
    #[serde(flatten)]
    pub options: SumoOptions,
    /// The robot's horizons (each manoeuvre's, in place and from standby) and zone length in
    /// these runs (the site's, or a what-if's).
    pub horizons: String,
    pub zod_length_m: f64,
    /// Main-road traffic ran this long before the side road's and the measurement began.
    pub warm_up_s: f64,
    pub by_demand: Vec<DemandRow>,
    /// The robot's totals over every level.
    pub conflicts_on_pass: u32,
    pub collisions: u32,
    /// The robot's worst run (most conflicts and collisions, then the longest p95 wait).
    pub worst: Option<RunSpec>,
    /// Runs SUMO did not finish, with why (their figures are left out, the others kept).
    pub failed_runs: Vec<FailedRun>,
    pub runtime_s: f64,
    /// What every robot run learned of the site's speeds, merged (`--learn-speed-cap` writes it).
    #[serde(skip)]
    pub learned_speed_cap: moderator::speed_cap::SpeedCapState,
}

/// Runs every demand level × seed × gate for the site `cfg` (read from `site`) in `out`.
pub fn run_site(cfg: &RobotConfig, site_path: &Path, o: &SumoOptions, out: &Path) -> anyhow::Result<SumoReport> {
    let started = std::time::Instant::now();
    let site = network::build(cfg, &out.join("network"), o.visibility_m)?;
    let mut specs = Vec::new();
    for &demand in &o.demands_veh_h {
        for seed in o.first_seed..o.first_seed + o.seeds {
            for gate in [Gate::Robot, Gate::NoRobot, Gate::Signal, Gate::NeverStop, Gate::Clairvoyant] {
                specs.push(RunSpec {
                    gate,
                    demand_veh_h: demand,
                    side_veh_h: o.side_veh_h,
                    connected_share: o.connected_share,
                    ignore_share: o.ignore_share,
                    seed,
                    duration_s: o.duration_s,
                    log: o.log,
                    speed_cap: o.speed_cap.clone(),
                });
            }
        }
    }
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<anyhow::Result<RunResult>>>> = Mutex::new((0..specs.len()).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..o.threads.max(1) {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(spec) = specs.get(i) else { break };
                let dir = run_dir(out, spec);
                let r = run::run(cfg, &site, spec, &dir).with_context(|| {
                    format!("{} at {} veh/h, seed {}", spec.gate.name(), spec.demand_veh_h, spec.seed)
                });
                results.lock().expect("no panics hold it")[i] = Some(r);
            });
        }
    });
    let mut done: Vec<(RunSpec, RunResult)> = Vec::new();
    let mut failed_runs = Vec::new();
    for (spec, r) in specs.iter().zip(results.into_inner().expect("threads done")) {
        match r.expect("every spec ran") {
            Ok(r) => done.push((spec.clone(), r)),
            Err(e) => {
                tracing::warn!("{e:#}");
                failed_runs.push(FailedRun { run: spec.clone(), error: format!("{e:#}") });
            }
        }
    }
    let pick = |demand: f64, gate: Gate| -> Vec<RunResult> {
        done.iter().filter(|(s, _)| s.demand_veh_h == demand && s.gate == gate).map(|(_, r)| r.clone()).collect()
    };
    let by_demand: Vec<DemandRow> = o
        .demands_veh_h
        .iter()
        .map(|&d| DemandRow {
            demand_veh_h: d,
            robot: GateFigures::of(&pick(d, Gate::Robot)),
            baseline_no_robot: GateFigures::of(&pick(d, Gate::NoRobot)),
            baseline_signal: GateFigures::of(&pick(d, Gate::Signal)),
            baseline_clairvoyant: GateFigures::of(&pick(d, Gate::Clairvoyant)),
            never_stop: GateFigures::of(&pick(d, Gate::NeverStop)),
        })
        .collect();
    let p95 = |r: &RunResult| r.waits_s.iter().copied().fold(0.0, f64::max);
    let worst = done
        .iter()
        .filter(|(s, _)| s.gate == Gate::Robot)
        .max_by(|a, b| {
            (a.1.conflicts + a.1.collisions)
                .cmp(&(b.1.conflicts + b.1.collisions))
                .then(p95(&a.1).total_cmp(&p95(&b.1)))
        })
        .map(|(s, _)| s.clone());
    let mut learned = moderator::speed_cap::SpeedCap::new(cfg.fusion.speed_cap_params(), Default::default());
    for (_, r) in &done {
        if let Some(s) = &r.speed_cap {
            learned.merge(s);
        }
    }
    Ok(SumoReport {
        learned_speed_cap: learned.state().clone(),
        site: site_path.display().to_string(),
        options: o.clone(),
        horizons: moderator::manoeuvre::describe(&cfg.manoeuvre, &cfg.placement()),
        zod_length_m: cfg.map.zod_length_m,
        warm_up_s: run::warm_up_s(&site),
        conflicts_on_pass: by_demand.iter().map(|r| r.robot.conflicts_on_pass).sum(),
        collisions: by_demand.iter().map(|r| r.robot.collisions).sum(),
        by_demand,
        worst,
        failed_runs,
        runtime_s: started.elapsed().as_secs_f64(),
    })
}

/// Where one run's SUMO files go (the route file and SUMO's outputs: it replays with `sumo`
/// alone for the baselines, with `moderator sumo --demand D --first-seed S --seeds 1` for the
/// robot).
pub fn run_dir(out: &Path, s: &RunSpec) -> PathBuf {
    out.join(format!("{}-{}vph-seed{}", s.gate.name(), s.demand_veh_h, s.seed))
}

/// The site acceptance report's table.
pub fn markdown(r: &SumoReport) -> String {
    let f = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.2}"));
    let mut s = format!(
        "Site `{}` (horizons: {}; zone {} m): {} seed(s) from {} × {:.0} s per demand level after {:.0} s of warm-up, side road {:.0} veh/h ({:.0} % ignore the robot), {:.0} % connected, wall visibility {:.1} m.\n\n| main road (veh/h per direction) | gate | merges | conflicts (TTC < 1.5 s or PET < 1 s) | collisions | wait mean / p95 (s) | side throughput (veh/h) | served | interventions / h | STOP share of requests | false STOP share |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
        r.site, r.horizons, r.zod_length_m, r.options.seeds, r.options.first_seed, r.options.duration_s, r.warm_up_s, r.options.side_veh_h, 100.0 * r.options.ignore_share, 100.0 * r.options.connected_share, r.options.visibility_m
    );
    for d in &r.by_demand {
        for (name, g) in [
            ("robot", &d.robot),
            ("no robot", &d.baseline_no_robot),
            ("fixed signal", &d.baseline_signal),
            ("clairvoyant gate", &d.baseline_clairvoyant),
            ("always PASS (check)", &d.never_stop),
        ] {
            s.push_str(&format!(
                "| {:.0} | {name} | {} | {} | {} | {} / {} | {:.0} | {} | {:.1} | {} | {} |\n",
                d.demand_veh_h,
                g.merges,
                g.conflicts_on_pass,
                g.collisions,
                f(g.wait_mean_s),
                f(g.wait_p95_s),
                g.side_throughput_veh_h,
                f(g.side_demand_served),
                g.interventions_per_h,
                f(g.stop_share),
                f(g.false_stop_share)
            ));
        }
    }
    if !r.failed_runs.is_empty() {
        s.push_str(&format!("\n{} run(s) SUMO did not finish (left out of the table):\n", r.failed_runs.len()));
        for f in &r.failed_runs {
            s.push_str(&format!("- {}\n", f.error.lines().next().unwrap_or("")));
        }
    }
    s
}

/// Waiting time and conflicts against demand, robot and baselines.
pub fn plot(r: &SumoReport, path: &Path) -> anyhow::Result<()> {
    use plotters::prelude::*;
    let draw = |labels: bool| -> Result<(), Box<dyn std::error::Error>> {
        let root = BitMapBackend::new(path, (1200, 450)).into_drawing_area();
        root.fill(&WHITE)?;
        let panels = root.split_evenly((1, 2));
        let max_d = r.by_demand.iter().map(|d| d.demand_veh_h).fold(1.0, f64::max) * 1.05;
        type Pick = fn(&DemandRow) -> &GateFigures;
        let series: [(&str, RGBColor, Pick); 4] = [
            ("robot", BLUE, |d| &d.robot),
            ("no robot", RED, |d| &d.baseline_no_robot),
            ("fixed signal", GREEN, |d| &d.baseline_signal),
            ("clairvoyant gate", BLACK, |d| &d.baseline_clairvoyant),
        ];
        for (k, panel) in panels.iter().enumerate() {
            let value = |g: &GateFigures| {
                if k == 0 {
                    g.wait_mean_s.unwrap_or(0.0)
                } else {
                    (g.conflicts_on_pass + g.collisions) as f64
                }
            };
            let max_y =
                r.by_demand.iter().flat_map(|d| series.iter().map(move |(_, _, g)| value(g(d)))).fold(1.0, f64::max)
                    * 1.15;
            let mut b = ChartBuilder::on(panel);
            b.margin(14);
            if labels {
                b.caption(
                    if k == 0 {
                        "side-road wait (mean, s) vs main-road demand (veh/h/dir)"
                    } else {
                        "conflicts + collisions vs demand"
                    },
                    ("sans-serif", 16),
                )
                .x_label_area_size(32)
                .y_label_area_size(44);
            }
            let mut chart = b.build_cartesian_2d(0.0..max_d, 0.0..max_y)?;
            if labels {
                chart.configure_mesh().draw()?;
            }
            for (name, color, g) in series {
                let pts: Vec<(f64, f64)> = r.by_demand.iter().map(|d| (d.demand_veh_h, value(g(d)))).collect();
                chart.draw_series(pts.iter().map(|p| Circle::new(*p, 4, color.filled())))?;
                let s = chart.draw_series(LineSeries::new(pts, color.stroke_width(2)))?;
                if labels {
                    s.label(name)
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2)));
                }
            }
            if labels {
                chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw()?;
            }
        }
        root.present()?;
        Ok(())
    };
    crate::kpi::draw_with_fallback(path, draw)
}
