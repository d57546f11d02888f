//! `moderator sumo`: what the robot does to traffic, in a closed loop with Eclipse SUMO on the
//! site's own map, against the baselines on the same seeds.

use std::path::PathBuf;

use anyhow::{anyhow, Context};

#[derive(clap::Args)]
pub struct Args {
    /// The robot's config: its map builds the SUMO network.
    #[arg(long, default_value = "configs/robot.toml")]
    site: PathBuf,
    /// Main-road demand levels, vehicles per hour in each direction (comma-separated).
    #[arg(long, value_delimiter = ',', default_values_t = vec![200.0, 600.0, 1000.0, 1400.0, 1800.0])]
    demand: Vec<f64>,
    #[arg(long, default_value_t = 20)]
    seeds: u64,
    #[arg(long, default_value_t = 1)]
    first_seed: u64,
    /// Simulated time per run (s): 20 seeds × 300 s are 100 min of traffic per level.
    #[arg(long, default_value_t = 300.0)]
    duration_s: f64,
    /// Side-road demand (veh/h), half turning each way.
    #[arg(long, default_value_t = 120.0)]
    side_veh_h: f64,
    /// Share of connected main-road cars (CAMs at 10 Hz).
    #[arg(long, default_value_t = 0.3)]
    connected: f64,
    /// Share of side-road drivers who ignore the robot and merge by their own sight.
    #[arg(long, default_value_t = 0.0)]
    ignore_share: f64,
    /// How far before the line a side-road driver sees the main road past the wall (m).
    #[arg(long, default_value_t = 2.0)]
    visibility_m: f64,
    #[arg(long, default_value = "out/sumo")]
    out: PathBuf,
    /// Print one JSON object (its last line) instead of the table.
    #[arg(long)]
    json: bool,
    /// Parallel SUMO runs (default: the cores available).
    #[arg(long)]
    threads: Option<usize>,
    /// Write every robot run's decision log (moderator.jsonl) into its folder.
    #[arg(long)]
    log: bool,
    /// What-if for the site: run with this decision.standby_to_block_s instead of the site's.
    #[arg(long)]
    standby_to_block_s: Option<f64>,
    /// Start every robot from this learned speed cap (a site's `fusion.speed_cap_state`, or a
    /// file `--learn-speed-cap` wrote).
    #[arg(long)]
    speed_cap_state: Option<PathBuf>,
    /// Write what the robot runs learned of the site's speeds (merged) to this file.
    #[arg(long)]
    learn_speed_cap: Option<PathBuf>,
    /// What-if for the site: run with this map.zod_length_m instead of the site's.
    #[arg(long)]
    zod_length_m: Option<f64>,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let Args {
        site,
        demand,
        seeds,
        first_seed,
        duration_s,
        side_veh_h,
        connected,
        ignore_share,
        visibility_m,
        out,
        json,
        threads,
        log,
        standby_to_block_s,
        zod_length_m,
        speed_cap_state,
        learn_speed_cap,
    } = a;
    let mut cfg = moderator::config::RobotConfig::load(&site)?;
    for (flag, v, key) in [
        ("standby-to-block-s", standby_to_block_s, &mut cfg.decision.standby_to_block_s),
        ("zod-length-m", zod_length_m, &mut cfg.map.zod_length_m),
    ] {
        if let Some(v) = v {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(anyhow!("--{flag} {v}: must not be negative"));
            }
            *key = v;
        }
    }
    let bad = |k: &str, v: f64, why: &str| Err(anyhow!("--{k} {v}: {why}"));
    if let Some(d) = demand.iter().find(|d| !(**d > 0.0 && **d <= 3600.0)) {
        return bad("demand", *d, "each level must be within (0, 3600] vehicles per hour");
    }
    if !(duration_s >= 10.0 && duration_s.is_finite()) {
        return bad("duration-s", duration_s, "must be at least 10 s");
    }
    if !(0.0..=3600.0).contains(&side_veh_h) {
        return bad("side-veh-h", side_veh_h, "must be within [0, 3600]");
    }
    if !(0.0..=1.0).contains(&connected) {
        return bad("connected", connected, "is a share within [0, 1]");
    }
    if !(0.0..=1.0).contains(&ignore_share) {
        return bad("ignore-share", ignore_share, "is a share within [0, 1]");
    }
    if seeds == 0 {
        return Err(anyhow!("--seeds 0: at least one seed"));
    }
    std::fs::create_dir_all(&out).with_context(|| format!("--out {}", out.display()))?;
    let threads = threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let o = simulation::sumo::SumoOptions {
        demands_veh_h: demand,
        seeds,
        first_seed,
        duration_s,
        side_veh_h,
        connected_share: connected,
        ignore_share,
        visibility_m,
        threads,
        log,
        speed_cap_state: speed_cap_state.as_ref().map(|p| p.display().to_string()),
        speed_cap: match &speed_cap_state {
            Some(p) => Some(moderator::speed_cap::SpeedCap::load(p)?),
            None => None,
        },
    };
    let r = simulation::sumo::run_site(&cfg, &site, &o, &out)?;
    std::fs::write(out.join("sumo.json"), serde_json::to_string_pretty(&r)?)?;
    if let Some(p) = &learn_speed_cap {
        moderator::speed_cap::SpeedCap::new(cfg.fusion.speed_cap_params(), r.learned_speed_cap.clone()).save(p)?;
    }
    std::fs::write(out.join("REPORT.md"), simulation::sumo::markdown(&r))?;
    simulation::sumo::plot(&r, &out.join("sumo.png"))?;
    if let Some(w) = &r.worst {
        std::fs::write(
            out.join("worst.json"),
            serde_json::to_string_pretty(&serde_json::json!({
                "run": w, "files": simulation::sumo::run_dir(&out, w),
                "replay": format!("moderator sumo --site {} --demand {} --first-seed {} --seeds 1 --duration-s {} --side-veh-h {} --connected {} --ignore-share {} --visibility-m {} --standby-to-block-s {} --zod-length-m {} --log", site.display(), w.demand_veh_h, w.seed, w.duration_s, w.side_veh_h, w.connected_share, w.ignore_share, visibility_m, cfg.decision.standby_to_block_s, r.zod_length_m),
            }))?,
        )?;
    }
    if json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        print!("{}", simulation::sumo::markdown(&r));
    }
    Ok(())
}
