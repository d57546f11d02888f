//! `polecam run`: the pipeline on the configured cameras, CPMs to the OBU.

use std::path::PathBuf;

use polecam::config::{Config, Overrides};
use polecam::pipeline::{self, RunOptions};
use polecam::samples::Stage;

#[derive(clap::Args)]
pub struct Args {
    #[arg(long)]
    config: PathBuf,
    /// Stop each camera after N frames.
    #[arg(long)]
    frames: Option<u64>,
    /// Write one JSON line per object and frame to FILE (`-` = stdout).
    #[arg(long)]
    objects_out: Option<String>,
    /// Write annotated frames into DIR.
    #[arg(long)]
    annotate: Option<PathBuf>,
    /// Send CPMs to the OBU at udp://HOST:PORT (overrides [obu] url).
    #[arg(long)]
    obu: Option<String>,
    /// Publish CPMs and health to the broker at mqtt://HOST:PORT or mqtts://… (overrides [mqtt] url).
    #[arg(long)]
    mqtt: Option<String>,
    /// uper | btp-b | gn (overrides [obu] framing).
    #[arg(long)]
    framing: Option<v2x::framing::Framing>,
    /// Record every sent message into a pcap file (overrides [obu] pcap).
    #[arg(long)]
    pcap: Option<String>,
    /// Record frames (masked), detections, objects, CPMs and health into an MCAP file
    /// (overrides [record] path); `polecam replay FILE` re-runs it.
    #[arg(long)]
    record: Option<String>,
    /// Play recordings as fast as possible instead of at their own rate.
    #[arg(long)]
    fast: bool,
    /// Only these cameras (repeatable).
    #[arg(long = "camera")]
    cameras: Vec<String>,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    // The command line goes into the config before it is validated: what is checked is what runs.
    let overrides = Overrides { obu_url: a.obu, framing: a.framing, pcap: a.pcap, mqtt_url: a.mqtt, record: a.record };
    let cfg = Config::load_with(&a.config, &overrides)?;
    let progress = a.objects_out.as_deref() != Some("-");
    let opts = RunOptions {
        frames: a.frames,
        objects_out: a.objects_out,
        annotate: a.annotate,
        realtime: a.fast.then_some(false),
        cameras: a.cameras,
        progress,
        stop_on_signals: true,
        ..Default::default()
    };
    let report = pipeline::run(cfg, opts)?;
    for c in &report.cameras {
        let p50 = |s: Stage| c.times.get(s).percentile(50.0).unwrap_or(f64::NAN);
        eprintln!(
            "camera {}: {} frames read, {} processed, {} dropped; input {:?}; median ms: roi {:.2}, inference {:.1}, decode {:.2}, track {:.3}, project {:.3}",
            c.name,
            c.frames_read,
            c.frames_processed,
            c.frames_dropped,
            c.input_size,
            p50(Stage::Roi),
            p50(Stage::Inference),
            p50(Stage::Decode),
            p50(Stage::Track),
            p50(Stage::Project)
        );
    }
    let e = &report.emit;
    eprintln!(
        "CPM: {} cycles, {} sent, {} send failures, {} objects sent ({} left out by the inclusion rules), {} cycles withheld (no frame since the last CPM), {:.1} s",
        e.cycles, e.cpms_sent, e.send_failures, e.objects_sent, e.objects_not_due, e.repeats_withheld, report.wall_s
    );
    if let Some(m) = &report.mqtt {
        use std::sync::atomic::Ordering::Relaxed;
        eprintln!(
            "MQTT: {} published, {} dropped while the broker was away, {} connects, {} connection errors",
            m.published.load(Relaxed),
            m.dropped.load(Relaxed),
            m.connects.load(Relaxed),
            m.connection_errors.load(Relaxed)
        );
    }
    eprintln!("stopped: {}", report.stopped_by);
    Ok(())
}
