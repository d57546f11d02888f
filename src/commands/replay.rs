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
    /// Replay from `detections` (the recorded detector output: the same CPM bytes) or
    /// `frames` (the detector again on the recorded images: exact from PNG frames of a
    /// recording with `privacy = "off"`, measured agreement from JPEG or masked ones).
    #[arg(long, default_value = "detections")]
    from: String,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let from_frames = match a.from.as_str() {
        "detections" => false,
        "frames" => true,
        other => anyhow::bail!("--from {other}: `detections` or `frames`"),
    };
    let r = replay::replay(&a.recording, &ReplayOptions { pcap: a.pcap, config: a.config, from_frames })?;
    if from_frames {
        eprintln!(
            "detector again on {} recorded frames: {} with exactly the recorded detections; {} of {} recorded detections matched (same class, IoU >= 0.5) by {} replayed",
            r.frames_redetected, r.frames_exact, r.detections_matched, r.detections_recorded, r.detections_replayed
        );
    }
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
    // From frames, a difference is the measurement (JPEG, masks); from detections, a fault.
    if !r.exact() && !from_frames {
        anyhow::bail!("the replay differs from the recording");
    }
    Ok(())
}
