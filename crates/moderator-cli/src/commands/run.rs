//! `moderator run`: the live robot on its sockets until Ctrl-C, SIGTERM or `--seconds`.

use std::path::PathBuf;

use moderator::config::RobotConfig;
use moderator::runner;
use tracing::Instrument;

#[derive(clap::Args)]
pub struct Args {
    #[arg(long)]
    config: PathBuf,
    /// Stop after this many seconds (default: run until Ctrl-C).
    #[arg(long)]
    seconds: Option<f64>,
    /// Record every input and decision into an MCAP file (overrides [record] path);
    /// `moderator replay FILE` re-runs it.
    #[arg(long)]
    record: Option<String>,
}

pub fn run(a: Args, rt: &tokio::runtime::Runtime) -> anyhow::Result<()> {
    let Args { config, seconds, record } = a;
    let mut cfg = RobotConfig::load(&config)?;
    if let Some(r) = record {
        // A command-line path is the shell's, not relative to the config file.
        cfg.record.path = Some(std::path::absolute(&r)?.display().to_string());
    }
    rt.block_on(async move {
        let (tx, rx) = tokio::sync::watch::channel(false);
        tokio::spawn(async move {
            // An orderly stop on Ctrl-C, on SIGTERM (systemd's stop, a script's
            // terminate) and after --seconds: the log, the broker's last status and the
            // recording are finished, not cut.
            let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).ok();
            let terminated = async {
                match term.as_mut() {
                    Some(t) => {
                        t.recv().await;
                    }
                    None => std::future::pending().await,
                }
            };
            let elapsed = async {
                match seconds {
                    Some(s) => tokio::time::sleep(std::time::Duration::from_secs_f64(s)).await,
                    None => std::future::pending().await,
                }
            };
            tokio::select! {
                _ = elapsed => {}
                _ = tokio::signal::ctrl_c() => {}
                _ = terminated => {}
            }
            let _ = tx.send(true);
        });
        // Every log line of the live loop carries the unit's span.
        let unit = tracing::info_span!("moderator", station_id = cfg.station_id);
        let stats = runner::run(cfg, rx).instrument(unit).await?;
        use std::sync::atomic::Ordering::Relaxed;
        eprintln!(
            "moderator: {} cycles, {} STOP, {} PASS, {} CPMs, {} CAMs, {} DENMs in; {} own CAMs, {} DENMs repeated",
            stats.cycles.load(Relaxed),
            stats.stops.load(Relaxed),
            stats.passes.load(Relaxed),
            stats.cpms.load(Relaxed),
            stats.cams.load(Relaxed),
            stats.denms.load(Relaxed),
            stats.cams_sent.load(Relaxed),
            stats.denms_repeated.load(Relaxed)
        );
        Ok(())
    })
}
