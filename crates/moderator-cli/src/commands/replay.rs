//! `moderator replay FILE.mcap`: a fresh decision core fed a recording's inputs at the
//! recorded clocks; exit 1 when any decision differs.

use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    recording: PathBuf,
    /// Replay with this config instead of the recorded one.
    #[arg(long)]
    config: Option<PathBuf>,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let Args { recording, config } = a;
    let r = moderator::record::replay(&recording, config.as_deref())?;
    eprintln!(
        "replay {}: {} inputs, {} cycles, {} decisions identical",
        recording.display(),
        r.inputs,
        r.cycles,
        r.identical
    );
    if let Some((i, want, got)) = r.first_difference {
        anyhow::bail!("cycle {i} decided differently: recorded {want}, replayed {got}");
    }
    Ok(())
}
