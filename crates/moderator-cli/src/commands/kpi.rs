//! `moderator kpi --log F`: the seed paper's KPIs from a moderator log.

use std::path::PathBuf;

use clap::ValueEnum;
use simulation::kpi;

#[derive(Clone, Copy, ValueEnum)]
enum Format {
    Markdown,
    Csv,
    Json,
}

#[derive(clap::Args)]
pub struct Args {
    #[arg(long)]
    log: PathBuf,
    /// CAM station id of the vehicle to follow (default: the one with most CAMs).
    #[arg(long)]
    vehicle: Option<u32>,
    #[arg(long, value_enum, default_value = "markdown")]
    format: Format,
    /// Write the timeline plot PNG here.
    #[arg(long)]
    plot: Option<PathBuf>,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let Args { log, vehicle, format, plot } = a;
    let r = kpi::compute(&log, vehicle, None)?;
    match format {
        Format::Markdown => print!("{}", kpi::markdown(&r.kpis)),
        Format::Csv => print!("{}", kpi::csv(&r.kpis)),
        Format::Json => println!("{}", serde_json::to_string(&r)?),
    }
    if let Some(p) = plot {
        kpi::plot(&r.timeline, &p)?;
    }
    Ok(())
}
