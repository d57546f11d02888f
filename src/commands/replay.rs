//! `polecam replay FILE.mcap`: a recording's detections through the tracker, the estimators and
//! the CPM scheduler again, on the recording's clocks; the rebuilt CPMs into a pcap and compared
//! with the recorded ones (see `polecam::pipeline::replay`).

use std::path::PathBuf;

use polecam::pipeline::replay::{self, ReplayOptions};

#[derive(clap::Args)]
pub struct Args {
    /// A recording of `polecam run --record`.
    recording: PathBuf,
    /// Write the rebuilt CPMs into this pcap (GN + BTP-B, as `polecam run --pcap`).
    #[arg(long)]
    pcap: Option<PathBuf>,
    /// Replay with this config instead of the recorded one (its calibrations must be the
    /// recording's).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Replay from: `detections` (the recorded detector output; the default and only mode
    /// so far — re-running the detector on recorded frames is not built yet).
    #[arg(long, default_value = "detections")]
    from: String,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    if a.from != "detections" {
        anyhow::bail!("--from {}: only `detections` is supported (re-running the detector on the recorded frames is not built yet)", a.from);
    }
    let r = replay::replay(&a.recording, &ReplayOptions { pcap: a.pcap, config: a.config })?;
    eprintln!(
        "replay {}: {} frames, {} cycles, {} CPMs rebuilt; {} of {} recorded CPMs byte-identical{}",
        a.recording.display(),
        r.frames,
        r.cycles,
        r.cpms.len(),
        r.identical,
        r.recorded,
        if r.exact() { "" } else { " — NOT the recording" }
    );
    if !r.exact() {
        anyhow::bail!("the replay differs from the recording");
    }
    Ok(())
}
