//! The `polecam` command line: a thin shell over the library.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{anyhow, Context};
use clap::{Parser, Subcommand};
use opencv::imgcodecs;
use opencv::prelude::*;

use polecam::config::{Config, ModelConfig};
use polecam::detect::{Decoder, Detector};
use polecam::pipeline::{self, RunOptions};
use polecam::roi::{Preprocessor, Rect};
use polecam::telemetry::Stage;
use polecam::types::class_name;

#[derive(Parser)]
#[command(name = "polecam", version, about = "Roadside perception appliance: cameras → YOLO → tracks → distance/speed → ETSI CPM")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Detect objects in one image (letterboxed to the model's input size).
    Detect {
        #[arg(long)]
        model: Option<PathBuf>,
        #[arg(long)]
        image: PathBuf,
        /// Print one JSON array instead of a table.
        #[arg(long)]
        json: bool,
        /// Input size WxH for models with dynamic H/W (default: the model's training size).
        #[arg(long, value_parser = parse_wxh)]
        input: Option<(u32, u32)>,
        /// Detect only inside this rectangle "X,Y,W,H" (the ROI), letterboxed into the input.
        #[arg(long, value_parser = parse_rect)]
        roi: Option<(u32, u32, u32, u32)>,
        #[arg(long, default_value_t = 0.25)]
        confidence: f32,
        #[arg(long, default_value_t = 0.45)]
        iou: f32,
        /// libonnxruntime.so.1.* (else ORT_DYLIB_PATH).
        #[arg(long)]
        onnxruntime_library: Option<PathBuf>,
    },
    /// Run the pipeline on the configured cameras.
    Run {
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
        /// uper | btp-b | gn (overrides [obu] framing).
        #[arg(long)]
        framing: Option<v2x::framing::Framing>,
        /// Record every sent message into a pcap file (overrides [obu] pcap).
        #[arg(long)]
        pcap: Option<String>,
        /// Play recordings as fast as possible instead of at their own rate.
        #[arg(long)]
        fast: bool,
        /// Only these cameras (repeatable).
        #[arg(long = "camera")]
        cameras: Vec<String>,
    },
    /// Check config, calibrations, sources, model, runtime library and endpoints; exit 1 on
    /// any problem.
    Check {
        #[arg(long)]
        config: PathBuf,
    },
    /// Measure the pipeline against its inference-only ceiling (see bench/README.md).
    Bench {
        #[arg(long)]
        config: PathBuf,
        /// Frames per stream in the throughput runs.
        #[arg(long, default_value_t = 300)]
        frames: u64,
        /// Frames whose prepared inputs the inference-only run replays.
        #[arg(long, default_value_t = 60)]
        inference_frames: usize,
        /// Seconds of real-time playback for the CPM object age (0 = skip).
        #[arg(long, default_value_t = 10.0)]
        realtime_seconds: f64,
        /// Print one JSON object instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Loop the recordings for a long accelerated run and check that memory, file
    /// descriptors, queues, tracker and object table stay flat.
    Soak {
        #[arg(long)]
        config: PathBuf,
        /// Frames per camera.
        #[arg(long, default_value_t = 25_000)]
        frames: u64,
        #[arg(long = "camera")]
        cameras: Vec<String>,
    },
    /// Listen for CAM/DENM/CPM datagrams in any framing and print one JSON line each.
    Listen {
        #[arg(long, default_value = "udp://0.0.0.0:4400")]
        bind: String,
        /// Stop after N datagrams.
        #[arg(long)]
        count: Option<u64>,
        #[arg(long)]
        pcap: Option<PathBuf>,
    },
    /// Calibrate a camera from GPS points: pixels given, found automatically in a video, or
    /// clicked on a local web page.
    Calibrate {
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
        #[arg(long, default_value_t = 40.0)]
        max_line_offset_px: f64,
        /// Serve the click-through page on 127.0.0.1.
        #[arg(long)]
        interactive: bool,
        #[arg(long, default_value_t = 8765)]
        port: u16,
    },
    /// Print the distance the pipeline assigns to a bottom-centre pixel.
    Distance {
        #[arg(long)]
        calibration: PathBuf,
        #[arg(long, value_parser = parse_pixel)]
        pixel: (f64, f64),
    },
}

fn parse_wxh(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s.split_once('x').ok_or_else(|| format!("'{s}' is not WxH"))?;
    let p = |v: &str| v.trim().parse::<u32>().map_err(|_| format!("'{s}' is not WxH"));
    let (w, h) = (p(w)?, p(h)?);
    if w == 0 || h == 0 || w % 32 != 0 || h % 32 != 0 {
        return Err(format!("'{s}': width and height must be positive multiples of 32"));
    }
    Ok((w, h))
}

fn parse_rect(s: &str) -> Result<(u32, u32, u32, u32), String> {
    let v: Vec<u32> = s.split(',').map(|p| p.trim().parse::<u32>()).collect::<Result<_, _>>().map_err(|_| format!("'{s}' is not X,Y,W,H"))?;
    match v[..] {
        [x, y, w, h] if w > 0 && h > 0 => Ok((x, y, w, h)),
        _ => Err(format!("'{s}' is not X,Y,W,H with positive W and H")),
    }
}

fn parse_latlon(s: &str) -> Result<(f64, f64), String> {
    let (a, b) = s.split_once(',').ok_or_else(|| format!("'{s}' is not LAT,LON"))?;
    let p = |x: &str| x.trim().parse::<f64>().ok().filter(|v| v.is_finite()).ok_or_else(|| format!("'{s}' is not LAT,LON"));
    let (lat, lon) = (p(a)?, p(b)?);
    if lat.abs() > 90.0 || lon.abs() > 180.0 {
        return Err(format!("'{s}' is not a WGS84 position in degrees"));
    }
    Ok((lat, lon))
}

fn parse_line(s: &str) -> anyhow::Result<Vec<(f64, f64)>> {
    s.split(';').map(|p| parse_pixel(p).map_err(|e| anyhow!("--line: {e}"))).collect()
}

fn parse_pixel(s: &str) -> Result<(f64, f64), String> {
    let (u, v) = s.split_once(',').ok_or_else(|| format!("'{s}' is not U,V"))?;
    let p = |x: &str| x.trim().parse::<f64>().ok().filter(|v| v.is_finite()).ok_or_else(|| format!("'{s}' is not U,V"));
    Ok((p(u)?, p(v)?))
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
        Command::Detect { model, image, json, input, roi, confidence, iou, onnxruntime_library } => {
            detect(model, image, json, input, roi, confidence, iou, onnxruntime_library)
        }
        Command::Run { config, frames, objects_out, annotate, obu, framing, pcap, fast, cameras } => {
            let cfg = Config::load(&config)?;
            let progress = objects_out.as_deref() != Some("-");
            let report = pipeline::run(
                cfg,
                RunOptions { frames, objects_out, annotate, obu_url: obu, framing, pcap, realtime: fast.then_some(false), cameras, progress, ..Default::default() },
            )?;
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
            eprintln!("CPM: {} cycles, {} sent, {} send failures, {:.1} s", report.emit.cycles, report.emit.cpms_sent, report.emit.send_failures, report.wall_s);
            Ok(())
        }
        Command::Listen { bind, count, pcap } => listen(&bind, count, pcap),
        Command::Soak { config, frames, cameras } => {
            let cfg = Config::load(&config)?;
            let r = polecam::soak::run(&cfg, frames, cameras)?;
            println!("{}", serde_json::to_string_pretty(&r)?);
            if !r.flat {
                return Err(anyhow!("soak: {}", r.problems.join("; ")));
            }
            Ok(())
        }
        Command::Check { config } => {
            let findings = polecam::check::run(&config);
            for f in &findings {
                println!("{} {}: {}", if !f.ok { "FAIL" } else if f.warning { "warn" } else { "ok  " }, f.what, f.detail);
            }
            let failed = findings.iter().filter(|f| !f.ok).count();
            if failed > 0 {
                return Err(anyhow!("{failed} problem(s) in {}", config.display()));
            }
            Ok(())
        }
        Command::Bench { config, frames, inference_frames, realtime_seconds, json } => {
            let cfg = Config::load(&config)?;
            let r = polecam::bench::run(&cfg, &polecam::bench::BenchOptions { frames, inference_frames, realtime_seconds })?;
            if json {
                println!("{r}");
            } else {
                println!("{}", serde_json::to_string_pretty(&r)?);
            }
            Ok(())
        }
        Command::Calibrate {
            frame, video, frame_index, line, origin, points, gps, track, clock_offset, max_clock_offset, out, report, camera, model, max_line_offset_px, interactive, port,
        } => {
            use polecam::calibration::{auto, gps as gpsio, web, wizard};
            let camera = camera.unwrap_or_else(|| out.file_stem().map_or("camera".into(), |s| s.to_string_lossy().to_string()));
            let mut inputs = Vec::new();
            let frame_mat = match (&frame, &video) {
                (Some(f), _) => {
                    inputs.push(f.display().to_string());
                    let m = imgcodecs::imread(f.as_os_str(), imgcodecs::IMREAD_COLOR)?;
                    if m.empty() {
                        return Err(anyhow!("--frame {}: not a readable image", f.display()));
                    }
                    m
                }
                (None, Some(v)) => {
                    use polecam::capture::FrameSource;
                    inputs.push(format!("{} frame {frame_index}", v.display()));
                    let mut src = polecam::capture::OpenCvSource::file(v)?;
                    let mut m = opencv::core::Mat::default();
                    for i in 0..=frame_index {
                        if src.read(&mut m)?.is_none() {
                            return Err(anyhow!("--video {}: has only {i} frames, --frame-index {frame_index} is beyond", v.display()));
                        }
                    }
                    m
                }
                (None, None) => return Err(anyhow!("give --frame IMAGE or --video VIDEO")),
            };
            let size = (frame_mat.cols() as u32, frame_mat.rows() as u32);
            let mut gps_points = match (&points, &gps) {
                (Some(p), None) => {
                    inputs.push(p.display().to_string());
                    gpsio::read_csv(p)?
                }
                (None, Some(g)) => {
                    inputs.push(g.display().to_string());
                    gpsio::read_any(g)?
                }
                (Some(_), Some(_)) => return Err(anyhow!("give either --points or --gps, not both")),
                (None, None) => return Err(anyhow!("give --points FILE.csv (pixels known) or --gps LOG with --video (automatic)")),
            };
            if interactive {
                let saved = web::serve(
                    web::Session { camera, frame: frame_mat, image_size: size, origin, points: gps_points, out, report_dir: report, inputs, max_line_offset_px },
                    port,
                )?;
                // The page already said so; stdout may be gone (a test or a closed terminal).
                use std::io::Write;
                let _ = writeln!(std::io::stdout(), "saved {}", saved.display());
                return Ok(());
            }
            let line = parse_line(line.as_deref().ok_or_else(|| anyhow!("--line \"u1,v1;u2,v2\" is needed (or use --interactive)"))?)?;
            let mut method = "gps-points".to_string();
            let mut notes = None;
            if gps.is_some() {
                let v = video.as_ref().ok_or_else(|| anyhow!("automatic mode (--gps) needs the drive-by --video"))?;
                let model = model.unwrap_or_else(polecam::assets::default_model);
                let tracks = auto::track_video(v, &model, None)?;
                let rl = polecam::geometry::ReferenceLine::new(&line).map_err(|e| anyhow!("--line: {e}"))?;
                let pairing = wizard::auto_pair(&tracks, &gps_points, &rl, origin, track, clock_offset, max_clock_offset, 5)?;
                eprintln!("automatic pairing: track {} with clock offset {:+.2} s, {} pairs (fit RMSE {:.2} m)", pairing.track_id, pairing.offset_s, pairing.points.len(), pairing.rmse_m);
                let (lo, hi) = pairing.offset_range_s;
                if clock_offset.is_none() && hi - lo > 0.5 {
                    eprintln!("warning: the clock offset is ambiguous over [{lo:+.2}, {hi:+.2}] s (a steady drive-by fits shifted clocks as well); measure it and pass --clock-offset");
                }
                method = "automatic".into();
                notes = Some(format!("track {} of {}, clock offset {:+.2} s", pairing.track_id, v.display(), pairing.offset_s));
                gps_points = pairing.points;
            }
            let input = wizard::WizardInput { camera, image_size: size, line, origin, points: gps_points, max_line_offset_px, inputs, method, notes };
            let o = wizard::compute(&input)?;
            for w in &o.warnings {
                eprintln!("warning: {w}");
            }
            let files = wizard::write_outputs(&o, &out, report.as_deref(), Some(&frame_mat))?;
            print!("{}", wizard::report_markdown(&o));
            for f in files {
                eprintln!("wrote {}", f.display());
            }
            Ok(())
        }
        Command::Distance { calibration, pixel } => {
            let cal = polecam::calibration::Calibration::load(&calibration)?;
            let (s, d, extrapolated) = cal.distance_at_pixel(pixel.0, pixel.1);
            println!("{}", serde_json::json!({"pixel": [pixel.0, pixel.1], "s": s, "distance_m": d, "extrapolated": extrapolated}));
            Ok(())
        }
    }
}

fn detect(
    model: Option<PathBuf>,
    image: PathBuf,
    json: bool,
    input: Option<(u32, u32)>,
    roi: Option<(u32, u32, u32, u32)>,
    confidence: f32,
    iou: f32,
    library: Option<PathBuf>,
) -> anyhow::Result<()> {
    let model = model.unwrap_or_else(polecam::assets::default_model);
    let img = imgcodecs::imread(image.as_os_str(), imgcodecs::IMREAD_COLOR).with_context(|| format!("image {}", image.display()))?;
    if img.empty() {
        return Err(anyhow!("image {}: not a readable image file", image.display()));
    }
    let mut mcfg = ModelConfig::default();
    mcfg.execution_providers = vec!["cpu".into()];
    let mut detector = Detector::load(&model, &mcfg, library.as_deref())?;
    let (iw, ih) = detector.fixed_input.or(input).unwrap_or(detector.default_input);
    let (w, h) = (img.cols() as u32, img.rows() as u32);
    let rect = roi.map_or(Rect::full(w, h), |(x, y, rw, rh)| Rect { x, y, width: rw, height: rh });
    let mut pre = Preprocessor::new(w, h, rect, &[], iw, ih).map_err(|e| anyhow!("--roi: {e}"))?;
    let bytes = polecam::capture::frame_bytes(&img).ok_or_else(|| anyhow!("image {}: not 8-bit BGR", image.display()))?;
    pre.run(bytes)?;
    let mut decoder = Decoder::new(confidence, iou, &[]);
    let mut dets = Vec::new();
    let lb = pre.letterbox;
    detector.infer(pre.input(), pre.input_shape(), |out, shape| decoder.decode(out, shape, &lb, &mut dets))??;
    if json {
        let arr: Vec<serde_json::Value> = dets
            .iter()
            .map(|d| {
                serde_json::json!({
                    "class": class_name(d.class_id),
                    "class_id": d.class_id,
                    "confidence": (d.confidence as f64 * 1e4).round() / 1e4,
                    "bbox": d.bbox.as_array().map(|v| (v as f64 * 10.0).round() / 10.0),
                })
            })
            .collect();
        println!("{}", serde_json::Value::Array(arr));
    } else {
        println!("{} ({}x{} → input {iw}x{ih}, {})", image.display(), w, h, detector.providers.summary());
        for d in &dets {
            let b = d.bbox;
            println!("{:>14} {:.3} [{:.1}, {:.1}, {:.1}, {:.1}]", class_name(d.class_id), d.confidence, b.x1, b.y1, b.x2, b.y2);
        }
    }
    Ok(())
}

fn listen(bind: &str, count: Option<u64>, pcap: Option<PathBuf>) -> anyhow::Result<()> {
    let addr = v2x::link::parse_udp_url(bind).map_err(|e| anyhow!("--bind: {e}"))?;
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    rt.block_on(async move {
        let pcap = match &pcap {
            Some(p) => Some(v2x::pcap::PcapWriter::create(p)?),
            None => None,
        };
        let mut rx = v2x::link::ObuReceiver::bind(addr, Default::default(), pcap).await?;
        eprintln!("listening on udp://{}", rx.local_addr()?);
        let mut n = 0u64;
        let stdout = std::io::stdout();
        loop {
            if count.is_some_and(|c| n >= c) {
                break;
            }
            let (from, result) = rx.recv().await?;
            n += 1;
            let line = match result {
                Ok(r) => serde_json::json!({
                    "from": from.to_string(),
                    "framing": r.framing,
                    "gn": r.gn,
                    "bytes": r.payload.len(),
                    "message": r.message,
                }),
                Err(rej) => serde_json::json!({"from": from.to_string(), "error": rej.kind.as_str(), "detail": rej.detail}),
            };
            use std::io::Write;
            let mut out = stdout.lock();
            writeln!(out, "{line}")?;
            out.flush()?;
        }
        Ok::<(), anyhow::Error>(())
    })
}
