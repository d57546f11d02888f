//! The `moderator` command line: a thin shell over the tools in [`commands`], each over the
//! robot's runtime (crate `moderator`) or its virtual-time worlds (crate `simulation`).

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod commands;

use commands::{campaign, check, kpi, replay, run, simulate, sumo};

#[derive(Parser)]
#[command(name = "moderator", version, about = "Robot-side traffic moderator for a non-line-of-sight merge")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run against live UDP input until interrupted.
    Run(run::Args),
    /// Re-run a recording's inputs through a fresh decision core at the recorded clocks and
    /// compare every decision; exit 1 if any differs.
    Replay(replay::Args),
    /// Validate the config and say what is wrong, before anything starts.
    Check(check::Args),
    /// Compute the seed paper's KPIs from a moderator log.
    Kpi(kpi::Args),
    /// Replay the seed paper's V2X experiment in virtual time.
    Simulate(simulate::Args),
    /// Monte-Carlo safety campaign: N randomized scenarios in virtual time, scored against the
    /// simulated ground truth (see campaign.rs for the metrics).
    Campaign(campaign::Args),
    /// What the robot does to traffic: a closed loop with Eclipse SUMO on the site's own map
    /// (robot, two baselines on the same seeds), and a site acceptance report.
    Sumo(sumo::Args),
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        .init();
    match real_main() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn real_main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Run(a) => {
            let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
            run::run(a, &rt)
        }
        Command::Replay(a) => replay::run(a),
        Command::Check(a) => check::run(a),
        Command::Kpi(a) => kpi::run(a),
        Command::Simulate(a) => simulate::run(a),
        Command::Campaign(a) => campaign::run(a),
        Command::Sumo(a) => sumo::run(a),
    }
}
