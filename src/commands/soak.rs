//! `polecam soak`: loop the recordings for a long, accelerated run and watch what must stay
//! flat — resident memory, open file descriptors, queue depths, tracker and object-table sizes.

use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use serde::Serialize;

use polecam::config::Config;
use polecam::pipeline::{self, RunOptions};

#[derive(Debug, Clone, Serialize)]
pub struct Sample {
    pub t_s: f64,
    pub frames: u64,
    pub rss_mib: f64,
    pub fds: usize,
    pub queue_depth: usize,
    pub tracks: usize,
    pub table: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct SoakReport {
    pub frames_per_camera: u64,
    pub frames_total: u64,
    pub wall_s: f64,
    pub samples: usize,
    /// Medians over the second tenth of the run (after warm-up) and over its last fifth.
    pub rss_mib_early: f64,
    pub rss_mib_late: f64,
    pub fds_early: usize,
    pub fds_late: usize,
    pub max_queue_depth: usize,
    pub queue_capacity: usize,
    pub max_tracks: usize,
    pub max_table: usize,
    pub flat: bool,
    pub problems: Vec<String>,
}

fn rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("VmRSS:"))?.split_whitespace().nth(1)?.parse::<f64>().ok())
        .map_or(f64::NAN, |kib| kib / 1024.0)
}

fn fds() -> usize {
    std::fs::read_dir("/proc/self/fd").map_or(0, |d| d.count())
}

fn median<T: Copy + PartialOrd>(v: &mut [T]) -> Option<T> {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Equal));
    v.get(v.len() / 2).copied()
}

/// Runs `frames` per camera with looping recordings as fast as possible.
pub fn run(cfg: &Config, frames: u64, cameras: Vec<String>) -> anyhow::Result<SoakReport> {
    let (tx, rx) = crossbeam_channel::bounded(1);
    let cfg2 = cfg.clone();
    let runner = std::thread::spawn(move || {
        pipeline::run(
            cfg2,
            RunOptions {
                frames: Some(frames),
                realtime: Some(false),
                looping: Some(true),
                cameras,
                observe: Some(tx),
                ..Default::default()
            },
        )
    });
    let (views, table) =
        rx.recv_timeout(Duration::from_secs(60)).map_err(|_| anyhow::anyhow!("pipeline did not start"))?;
    let start = Instant::now();
    let capacity: usize = views.iter().map(|v| v.queue.capacity()).sum();
    let mut samples = Vec::new();
    while !runner.is_finished() {
        std::thread::sleep(Duration::from_millis(250));
        samples.push(Sample {
            t_s: start.elapsed().as_secs_f64(),
            frames: views.iter().map(|v| v.frames_processed()).sum(),
            rss_mib: rss_mib(),
            fds: fds(),
            queue_depth: views.iter().map(|v| v.queue.len()).sum(),
            tracks: views.iter().map(|v| v.tracks_alive.load(Ordering::Relaxed)).sum(),
            table: table.len(),
        });
    }
    let report = runner.join().map_err(|_| anyhow::anyhow!("pipeline panicked"))??;
    let n = samples.len();
    let window = |a: usize, b: usize| &samples[a.min(n)..b.min(n).max(a.min(n))];
    let early = window(n / 10, (n / 5).max(n / 10 + 1));
    let late = window(n - n / 5, n);
    let (mut re, mut rl): (Vec<f64>, Vec<f64>) =
        (early.iter().map(|s| s.rss_mib).collect(), late.iter().map(|s| s.rss_mib).collect());
    let (mut fe, mut fl): (Vec<usize>, Vec<usize>) =
        (early.iter().map(|s| s.fds).collect(), late.iter().map(|s| s.fds).collect());
    let rss_mib_early = median(&mut re).unwrap_or(f64::NAN);
    let rss_mib_late = median(&mut rl).unwrap_or(f64::NAN);
    let fds_early = median(&mut fe).unwrap_or(0);
    let fds_late = median(&mut fl).unwrap_or(0);
    let max_queue_depth = samples.iter().map(|s| s.queue_depth).max().unwrap_or(0);
    let max_tracks = samples.iter().map(|s| s.tracks).max().unwrap_or(0);
    let max_table = samples.iter().map(|s| s.table).max().unwrap_or(0);
    let mut problems = Vec::new();
    if n < 8 {
        problems.push(format!("only {n} samples: run longer"));
    }
    // Allocator noise on a 700 MiB process is a few MiB; a leak of even 1 KiB/frame shows.
    if rss_mib_late - rss_mib_early > 16.0 {
        problems.push(format!("resident memory grew from {rss_mib_early:.1} to {rss_mib_late:.1} MiB"));
    }
    if fds_late > fds_early + 2 {
        problems.push(format!("open file descriptors grew from {fds_early} to {fds_late}"));
    }
    if max_queue_depth > capacity {
        problems.push(format!("queue depth {max_queue_depth} above capacity {capacity}"));
    }
    if max_tracks > 500 || max_table > 500 {
        problems.push(format!("tracker ({max_tracks}) or object table ({max_table}) grew without bound"));
    }
    Ok(SoakReport {
        frames_per_camera: frames,
        frames_total: report.cameras.iter().map(|c| c.frames_processed).sum(),
        wall_s: report.wall_s,
        samples: n,
        rss_mib_early,
        rss_mib_late,
        fds_early,
        fds_late,
        max_queue_depth,
        queue_capacity: capacity,
        max_tracks,
        max_table,
        flat: problems.is_empty(),
        problems,
    })
}

#[derive(clap::Args)]
pub struct Args {
    #[arg(long)]
    config: std::path::PathBuf,
    /// Frames per camera.
    #[arg(long, default_value_t = 25_000)]
    frames: u64,
    #[arg(long = "camera")]
    cameras: Vec<String>,
}

/// Prints the report as JSON; fails when something did not stay flat.
pub fn run_command(a: Args) -> anyhow::Result<()> {
    let cfg = Config::load(&a.config)?;
    let r = run(&cfg, a.frames, a.cameras)?;
    println!("{}", serde_json::to_string_pretty(&r)?);
    if !r.flat {
        return Err(anyhow::anyhow!("soak: {}", r.problems.join("; ")));
    }
    Ok(())
}
