//! `polecam calibrate` — the wizard that turns GPS points into a camera's calibration file —
//! and `polecam distance`, which reads one back. The wizard's parts: GPS inputs ([`gps`]), the
//! fits ([`fit`]), the computation and its report ([`wizard`]), the automatic pairing of a
//! drive-by with its GPS log ([`auto`]) and the click-through page ([`web`]).

pub mod auto;
pub mod fit;
pub mod gps;
pub mod pairing;
pub mod report;
pub mod web;
pub mod wizard;

use std::path::PathBuf;

use anyhow::anyhow;
use opencv::imgcodecs;
use opencv::prelude::*;

use polecam::capture::{FrameSource, OpenCvSource};
use polecam::config::Config;
use polecam::geometry::{Calibration, ReferenceLine};

#[derive(clap::Args)]
pub struct Args {
    /// The camera frame (image file).
    #[arg(long)]
    frame: Option<PathBuf>,
    /// A video: its frame `--frame-index` is the frame; with `--gps`, the drive-by to track.
    #[arg(long)]
    video: Option<PathBuf>,
    #[arg(long, default_value_t = 0)]
    frame_index: u32,
    /// Reference line in pixels, camera end first: "u1,v1;u2,v2[;...]".
    #[arg(long)]
    line: Option<String>,
    /// Camera origin, WGS84 "LAT,LON".
    #[arg(long, value_parser = parse_latlon)]
    origin: (f64, f64),
    /// Points CSV (`lat,lon[,timestamp][,u,v]` with a header).
    #[arg(long)]
    points: Option<PathBuf>,
    /// Timestamped GPS log (NMEA or CSV) of a drive-by in `--video` (automatic mode).
    #[arg(long)]
    gps: Option<PathBuf>,
    /// The test vehicle's track id (automatic mode; default: the best-fitting track).
    #[arg(long)]
    track: Option<u16>,
    /// Video time minus GPS time of the first fix, seconds (default: estimated).
    #[arg(long)]
    clock_offset: Option<f64>,
    #[arg(long, default_value_t = 10.0)]
    max_clock_offset: f64,
    #[arg(long)]
    out: PathBuf,
    /// Write report.md/json, overlay.png and fit.png here.
    #[arg(long)]
    report: Option<PathBuf>,
    /// Camera name in the file (default: the --out file's stem).
    #[arg(long)]
    camera: Option<String>,
    #[arg(long)]
    model: Option<PathBuf>,
    /// Automatic mode: take the detector's and tracker's settings from this site config
    /// (default: the `[model]` and `[tracker]` defaults).
    #[arg(long)]
    config: Option<PathBuf>,
    #[arg(long, default_value_t = 40.0)]
    max_line_offset_px: f64,
    /// Lane width (m), for numbering lanes; estimated from points in other lanes when absent.
    #[arg(long)]
    lane_width: Option<f64>,
    /// The lanes of the road the pole reports, `LO..HI` (lane numbers as in the points' `lane`
    /// column), where the points cover fewer: `--road-lanes=-3..0` for a four-lane road
    /// surveyed in lanes 0 and -1. Objects beyond the road are not sent. Default: the lanes
    /// with points.
    #[arg(long, value_parser = parse_lane_range, allow_hyphen_values = true)]
    road_lanes: Option<(i32, i32)>,
    /// Serve the click-through page on 127.0.0.1.
    #[arg(long)]
    interactive: bool,
    #[arg(long, default_value_t = 8765)]
    port: u16,
}

fn parse_lane_range(s: &str) -> Result<(i32, i32), String> {
    let (lo, hi) = s.split_once("..").ok_or_else(|| format!("'{s}': expected LO..HI, e.g. -3..0"))?;
    let n = |t: &str| t.trim().parse::<i32>().map_err(|e| format!("'{s}': lane number '{t}': {e}"));
    let (lo, hi) = (n(lo)?, n(hi)?);
    if lo > 0 || hi < 0 || lo > hi {
        return Err(format!("'{s}': the road's lanes must run from LO <= 0 to HI >= 0 (lane 0 is the calibrated one)"));
    }
    Ok((lo, hi))
}

fn parse_latlon(s: &str) -> Result<(f64, f64), String> {
    let (a, b) = s.split_once(',').ok_or_else(|| format!("'{s}' is not LAT,LON"))?;
    let p =
        |x: &str| x.trim().parse::<f64>().ok().filter(|v| v.is_finite()).ok_or_else(|| format!("'{s}' is not LAT,LON"));
    let (lat, lon) = (p(a)?, p(b)?);
    if lat.abs() > 90.0 || lon.abs() > 180.0 {
        return Err(format!("'{s}' is not a WGS84 position in degrees"));
    }
    Ok((lat, lon))
}

fn parse_pixel(s: &str) -> Result<(f64, f64), String> {
    let (u, v) = s.split_once(',').ok_or_else(|| format!("'{s}' is not U,V"))?;
    let p = |x: &str| x.trim().parse::<f64>().ok().filter(|v| v.is_finite()).ok_or_else(|| format!("'{s}' is not U,V"));
    Ok((p(u)?, p(v)?))
}

fn parse_line(s: &str) -> anyhow::Result<Vec<(f64, f64)>> {
    s.split(';').map(|p| parse_pixel(p).map_err(|e| anyhow!("--line: {e}"))).collect()
}

/// The calibration frame: an image file, or frame `index` of a video.
fn read_frame(a: &Args, inputs: &mut Vec<String>) -> anyhow::Result<opencv::core::Mat> {
    match (&a.frame, &a.video) {
        (Some(f), _) => {
            inputs.push(f.display().to_string());
            let m = imgcodecs::imread(f.as_os_str(), imgcodecs::IMREAD_COLOR)?;
            if m.empty() {
                return Err(anyhow!("--frame {}: not a readable image", f.display()));
            }
            Ok(m)
        }
        (None, Some(v)) => {
            inputs.push(format!("{} frame {}", v.display(), a.frame_index));
            let mut src = OpenCvSource::file(v)?;
            let mut m = opencv::core::Mat::default();
            for i in 0..=a.frame_index {
                if src.read(&mut m)?.is_none() {
                    return Err(anyhow!(
                        "--video {}: has only {i} frames, --frame-index {} is beyond",
                        v.display(),
                        a.frame_index
                    ));
                }
            }
            Ok(m)
        }
        (None, None) => Err(anyhow!("give --frame IMAGE or --video VIDEO")),
    }
}

fn read_points(a: &Args, inputs: &mut Vec<String>) -> anyhow::Result<Vec<gps::GpsPoint>> {
    match (&a.points, &a.gps) {
        (Some(p), None) => {
            inputs.push(p.display().to_string());
            Ok(gps::read_csv(p)?)
        }
        (None, Some(g)) => {
            inputs.push(g.display().to_string());
            Ok(gps::read_any(g)?)
        }
        (Some(_), Some(_)) => Err(anyhow!("give either --points or --gps, not both")),
        (None, None) => Err(anyhow!("give --points FILE.csv (pixels known) or --gps LOG with --video (automatic)")),
    }
}

/// Automatic mode: track the drive-by and pair the test vehicle's track with the GPS log.
fn pair_automatically(
    a: &Args,
    line: &[(f64, f64)],
    points: &[gps::GpsPoint],
) -> anyhow::Result<(Vec<gps::GpsPoint>, String)> {
    let v = a.video.as_ref().ok_or_else(|| anyhow!("automatic mode (--gps) needs the drive-by --video"))?;
    let site = a.config.as_deref().map(Config::load).transpose()?;
    let settings = auto::TrackingSettings::from_site(site.as_ref(), a.model.clone());
    let tracks = auto::track_video(v, &settings)?;
    let rl = ReferenceLine::new(line).map_err(|e| anyhow!("--line: {e}"))?;
    let pairing = pairing::auto_pair(
        &tracks,
        points,
        &rl,
        a.origin,
        pairing::PairingSearch {
            only_track: a.track,
            offset: a.clock_offset,
            max_offset_s: a.max_clock_offset,
            min_pairs: 5,
        },
    )?;
    eprintln!(
        "automatic pairing: track {} with clock offset {:+.2} s, {} pairs (fit RMSE {:.2} m)",
        pairing.track_id,
        pairing.offset_s,
        pairing.points.len(),
        pairing.rmse_m
    );
    let (lo, hi) = pairing.offset_range_s;
    if a.clock_offset.is_none() && hi - lo > 0.5 {
        eprintln!("warning: the clock offset is ambiguous over [{lo:+.2}, {hi:+.2}] s (a steady drive-by fits shifted clocks as well); measure it and pass --clock-offset");
    }
    let notes = format!("track {} of {}, clock offset {:+.2} s", pairing.track_id, v.display(), pairing.offset_s);
    Ok((pairing.points, notes))
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let camera = a
        .camera
        .clone()
        .unwrap_or_else(|| a.out.file_stem().map_or("camera".into(), |s| s.to_string_lossy().to_string()));
    let mut inputs = Vec::new();
    let frame = read_frame(&a, &mut inputs)?;
    let image_size = (frame.cols() as u32, frame.rows() as u32);
    let mut points = read_points(&a, &mut inputs)?;
    if a.interactive {
        let session = web::Session {
            camera,
            frame,
            image_size,
            origin: a.origin,
            points,
            out: a.out,
            report_dir: a.report,
            inputs,
            max_line_offset_px: a.max_line_offset_px,
            lane_width_m: a.lane_width,
            road_lanes: a.road_lanes,
        };
        let saved = web::serve(session, a.port)?;
        // The page already said so; stdout may be gone (a test or a closed terminal).
        use std::io::Write;
        let _ = writeln!(std::io::stdout(), "saved {}", saved.display());
        return Ok(());
    }
    let line = parse_line(
        a.line.as_deref().ok_or_else(|| anyhow!("--line \"u1,v1;u2,v2\" is needed (or use --interactive)"))?,
    )?;
    let (mut method, mut notes) = ("gps-points".to_string(), None);
    if a.gps.is_some() {
        let (paired, n) = pair_automatically(&a, &line, &points)?;
        (points, method, notes) = (paired, "automatic".into(), Some(n));
    }
    let input = wizard::WizardInput {
        camera,
        image_size,
        line,
        origin: a.origin,
        points,
        max_line_offset_px: a.max_line_offset_px,
        inputs,
        method,
        notes,
        lane_width_m: a.lane_width,
        road_lanes: a.road_lanes,
    };
    let o = wizard::compute(&input)?;
    for w in &o.warnings {
        eprintln!("warning: {w}");
    }
    let files = report::write_outputs(&o, &a.out, a.report.as_deref(), Some(&frame))?;
    print!("{}", report::report_markdown(&o));
    for f in files {
        eprintln!("wrote {}", f.display());
    }
    Ok(())
}

#[derive(clap::Args)]
pub struct DistanceArgs {
    #[arg(long)]
    calibration: PathBuf,
    #[arg(long, value_parser = parse_pixel)]
    pixel: (f64, f64),
}

/// `polecam distance`: the distance the pipeline assigns to a bottom-centre pixel.
pub fn distance(a: DistanceArgs) -> anyhow::Result<()> {
    let cal = Calibration::load(&a.calibration)?;
    let (s, d, extrapolated) = cal.distance_at_pixel(a.pixel.0, a.pixel.1);
    println!(
        "{}",
        serde_json::json!({"pixel": [a.pixel.0, a.pixel.1], "s": s, "distance_m": d, "extrapolated": extrapolated})
    );
    Ok(())
}
