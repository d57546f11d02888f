//! `moderator campaign`: the Monte-Carlo safety campaign in virtual time, or one scenario of it
//! again.

use std::path::PathBuf;

use simulation::campaign;

#[derive(clap::Args)]
pub struct Args {
    #[arg(long, default_value_t = 1000)]
    scenarios: u64,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// The scenario distribution (default: the built-in one, as configs/campaign.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Print one JSON object (its last line) instead of tables.
    #[arg(long)]
    json: bool,
    /// Folder for failing scenarios (replayable files), the plot and the report.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Re-run one scenario file written by a campaign instead (its log goes to --out).
    #[arg(long)]
    replay: Option<PathBuf>,
    /// Re-run scenario INDEX of --seed alone instead (its log goes to --out).
    #[arg(long)]
    index: Option<u64>,
    /// Worker threads (default: the cores available).
    #[arg(long)]
    threads: Option<usize>,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let Args { scenarios, seed, config, json, out, replay, index, threads } = a;
    let cfg = match &config {
        Some(p) => campaign::CampaignConfig::load(p)?,
        None => campaign::CampaignConfig::default(),
    };
    let one = match (replay, index) {
        (Some(file), _) => Some(campaign::read_scenario(&file)?),
        (None, Some(i)) => Some(campaign::Scenario::sample(&cfg, seed, i)),
        (None, None) => None,
    };
    if let Some(s) = one {
        let r = campaign::replay(&s, &cfg, out.as_deref())?;
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(());
    }
    let threads = threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let started = std::time::Instant::now();
    let results = campaign::run_all(&cfg, scenarios, seed, threads)?;
    let runtime = started.elapsed().as_secs_f64();
    let r = campaign::report(&results, seed, runtime, out.as_deref())?;
    if let Some(dir) = &out {
        std::fs::create_dir_all(dir)?;
        std::fs::write(dir.join("campaign.json"), serde_json::to_string_pretty(&r)?)?;
        std::fs::write(dir.join("campaign.md"), campaign::markdown(&r))?;
        campaign::plot(&r, &dir.join("by_condition.png"))?;
    }
    if json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        print!("{}", campaign::markdown(&r));
        println!("\ntargets: {}", serde_json::to_string(&r.targets)?);
    }
    Ok(())
}
