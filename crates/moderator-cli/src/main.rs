//! The `moderator` command line.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{anyhow, Context};
use clap::{Parser, Subcommand, ValueEnum};

use moderator::config::RobotConfig;
use moderator::runner;
use simulation::{campaign, kpi, simulate};

#[derive(Parser)]
#[command(name = "moderator", version, about = "Robot-side traffic moderator for a non-line-of-sight merge")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum)]
enum Format {
    Markdown,
    Csv,
    Json,
}

#[derive(Subcommand)]
enum Command {
    /// Run against live UDP input until interrupted.
    Run {
        #[arg(long)]
        config: PathBuf,
        /// Stop after this many seconds (default: run until Ctrl-C).
        #[arg(long)]
        seconds: Option<f64>,
        /// Record every input and decision into an MCAP file (overrides [record] path);
        /// `moderator replay FILE` re-runs it.
        #[arg(long)]
        record: Option<String>,
    },
    /// Re-run a recording's inputs through a fresh decision core at the recorded clocks and
    /// compare every decision; exit 1 if any differs.
    Replay {
        recording: PathBuf,
        /// Replay with this config instead of the recorded one.
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Validate the config and say what is wrong, before anything starts.
    Check {
        #[arg(long)]
        config: PathBuf,
    },
    /// Compute the seed paper's KPIs from a moderator log.
    Kpi {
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
    },
    /// Replay the seed paper's V2X experiment in virtual time.
    Simulate {
        #[arg(long)]
        scenario: PathBuf,
        /// Folder for the moderator log and the timeline plot (default: out/simulate).
        #[arg(long, default_value = "out/simulate")]
        out: PathBuf,
        #[arg(long)]
        json: bool,
        /// Pace virtual time to the wall clock (the run takes the scenario's duration).
        #[arg(long)]
        realtime: bool,
        /// Also send every STOP/PASS here: udp://HOST:PORT or ws://HOST:PORT/TOPIC (rosbridge).
        #[arg(long)]
        gesture_sink: Option<String>,
        /// With --realtime: publish what the robot hears to this broker (mqtt://HOST:PORT) on
        /// the senders' tile topics, to feed a live `moderator run` over MQTT.
        #[arg(long)]
        mqtt: Option<String>,
        /// With --realtime: send the local road user's merge signal to udp://HOST:PORT too.
        #[arg(long)]
        merge_to: Option<String>,
    },
    /// Monte-Carlo safety campaign: N randomized scenarios in virtual time, scored against the
    /// simulated ground truth (see campaign.rs for the metrics).
    Campaign {
        #[arg(long, default_value_t = 1000)]
        scenarios: u64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// The scenario distribution (default: the built-in one, as configs/campaign.toml).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Print one JSON object (its last line) instead of tables.
        #[arg(long)]
        json: bool,
        /// Folder for failing scenarios (replayable files), the plot and the report.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Re-run one scenario file written by a campaign instead (its log goes to --out).
        #[arg(long)]
        replay: Option<PathBuf>,
        /// Re-run scenario INDEX of --seed alone instead (its log goes to --out).
        #[arg(long)]
        index: Option<u64>,
        /// Worker threads (default: the cores available).
        #[arg(long)]
        threads: Option<usize>,
    },
    /// What the robot does to traffic: a closed loop with Eclipse SUMO on the site's own map
    /// (robot, two baselines on the same seeds), and a site acceptance report.
    Sumo {
        /// The robot's config: its map builds the SUMO network.
        #[arg(long, default_value = "configs/robot.toml")]
        site: PathBuf,
        /// Main-road demand levels, vehicles per hour in each direction (comma-separated).
        #[arg(long, value_delimiter = ',', default_values_t = vec![200.0, 600.0, 1000.0, 1400.0, 1800.0])]
        demand: Vec<f64>,
        #[arg(long, default_value_t = 20)]
        seeds: u64,
        #[arg(long, default_value_t = 1)]
        first_seed: u64,
        /// Simulated time per run (s): 20 seeds × 300 s are 100 min of traffic per level.
        #[arg(long, default_value_t = 300.0)]
        duration_s: f64,
        /// Side-road demand (veh/h), half turning each way.
        #[arg(long, default_value_t = 120.0)]
        side_veh_h: f64,
        /// Share of connected main-road cars (CAMs at 10 Hz).
        #[arg(long, default_value_t = 0.3)]
        connected: f64,
        /// Share of side-road drivers who ignore the robot and merge by their own sight.
        #[arg(long, default_value_t = 0.0)]
        ignore_share: f64,
        /// How far before the line a side-road driver sees the main road past the wall (m).
        #[arg(long, default_value_t = 2.0)]
        visibility_m: f64,
        #[arg(long, default_value = "out/sumo")]
        out: PathBuf,
        /// Print one JSON object (its last line) instead of the table.
        #[arg(long)]
        json: bool,
        /// Parallel SUMO runs (default: the cores available).
        #[arg(long)]
        threads: Option<usize>,
        /// Write every robot run's decision log (moderator.jsonl) into its folder.
        #[arg(long)]
        log: bool,
        /// What-if for the site: run with this decision.tau_th_s instead of the site's.
        #[arg(long)]
        tau_th_s: Option<f64>,
        /// What-if for the site: run with this map.zod_length_m instead of the site's.
        #[arg(long)]
        zod_length_m: Option<f64>,
    },
}

#[allow(clippy::too_many_arguments)]
fn campaign(
    scenarios: u64,
    seed: u64,
    config: Option<PathBuf>,
    json: bool,
    out: Option<PathBuf>,
    replay: Option<PathBuf>,
    index: Option<u64>,
    threads: Option<usize>,
) -> anyhow::Result<()> {
    let cfg = match &config {
        Some(p) => campaign::CampaignConfig::load(p)?,
        None => campaign::CampaignConfig::default(),
    };
    let one = match (replay, index) {
        (Some(file), _) => Some(campaign::read_scenario(&file)?),
        (None, Some(i)) => Some(campaign::Scenario::sample(&cfg, seed, i)),
        (None, None) => None,
    };
    if let Some(s) = one {
        let r = campaign::replay(&s, &cfg, out.as_deref())?;
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(());
    }
    let threads = threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let started = std::time::Instant::now();
    let results = campaign::run_all(&cfg, scenarios, seed, threads)?;
    let runtime = started.elapsed().as_secs_f64();
    let r = campaign::report(&results, seed, runtime, out.as_deref())?;
    if let Some(dir) = &out {
        std::fs::create_dir_all(dir)?;
        std::fs::write(dir.join("campaign.json"), serde_json::to_string_pretty(&r)?)?;
        std::fs::write(dir.join("campaign.md"), campaign::markdown(&r))?;
        campaign::plot(&r, &dir.join("by_condition.png"))?;
    }
    if json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        print!("{}", campaign::markdown(&r));
        println!("\ntargets: {}", serde_json::to_string(&r.targets)?);
    }
    Ok(())
}

/// `moderator check`: every problem of the config at once (one FAIL line each), then the ports,
/// the telemetry address and the broker.
fn check(config: &std::path::Path) -> anyhow::Result<()> {
    let cfg = match RobotConfig::load(config) {
        Ok(c) => c,
        Err(e) => {
            // One FAIL line per problem, as `polecam check` prints them.
            let problems = e.problems();
            for p in &problems {
                println!("FAIL config {}: {p}", config.display());
            }
            return Err(anyhow!("{}: {} problem(s)", config.display(), problems.len()));
        }
    };
    let road = cfg.road().map_err(|e| anyhow!(e))?;
    let on = road.project(0.0, 0.0);
    // The ports the moderator will listen on must be free now.
    for (key, url) in [("obu.listen", Some(&cfg.obu.listen)), ("merge.listen", cfg.merge.listen.as_ref())] {
        if let Some(url) = url.filter(|u| !u.starts_with("eth://")) {
            let addr = v2x::link::parse_udp_url(url).map_err(|e| anyhow!("{key}: {e}"))?;
            std::net::UdpSocket::bind(addr)
                .map_err(|e| anyhow!("{key} = {url}: cannot bind ({e}); is another moderator running?"))?;
        }
    }
    if let Some(t) = &cfg.telemetry.listen {
        std::net::TcpListener::bind(t).map_err(|e| anyhow!("telemetry.listen = {t}: cannot bind ({e})"))?;
    }
    println!(
        "config {}: ok; robot {:.1} m from the road line at {:.1} m along it; ZoD {} x {} m; gesture sink {}",
        config.display(),
        on.lateral_m.abs(),
        on.along_m,
        cfg.map.zod_length_m,
        cfg.map.zod_width_m,
        cfg.gesture.sink
    );
    if let Some(url) = &cfg.mqtt.url {
        let subs = moderator::broker::subscriptions(&cfg).map_err(|e| anyhow!("{}: {e}", config.display()))?;
        let options = cfg
            .mqtt
            .options(&format!("moderator-{}-check", cfg.station_id), None, |p| cfg.resolve(p))
            .map_err(|e| anyhow!("{}: {e}", config.display()))?;
        let probe = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()?
            .block_on(v2x::mqtt::probe_all(&options, std::time::Duration::from_secs(5)));
        let status = match probe {
            Ok(b) => format!("broker {b} accepted the connection"),
            Err(e) if e.transient => {
                format!("WARN broker unreachable now ({e}); the moderator starts and keeps retrying")
            }
            Err(e) => return Err(anyhow!("mqtt.url {url}: the broker refused: {e}")),
        };
        println!(
            "MQTT: {url}: {status}; subscribing {} filters over {:.0} m around the robot: {:?}",
            subs.len(),
            2.0 * moderator::broker::area_half_side_m(&cfg),
            subs.iter().map(|s| &s.0).collect::<Vec<_>>()
        );
    }
    if let Some(l) = cfg.ros_link() {
        println!(
            "ROS: rosbridge {}; gestures {}; state {}; subscribing {:?}",
            l.url,
            l.gesture_topic.as_deref().unwrap_or("(not to ROS)"),
            l.state_topic.as_deref().unwrap_or("(off)"),
            l.inputs.subscriptions()
        );
    }
    Ok(())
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
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    match Cli::parse().command {
        Command::Replay { recording, config } => {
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
        Command::Run { config, seconds, record } => {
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
                let stats = runner::run(cfg, rx).await?;
                use std::sync::atomic::Ordering::Relaxed;
                eprintln!(
                    "moderator: {} cycles, {} STOP, {} PASS, {} CPMs, {} CAMs, {} DENMs in; {} own CAMs, {} DENMs repeated",
                    stats.cycles.load(Relaxed), stats.stops.load(Relaxed), stats.passes.load(Relaxed), stats.cpms.load(Relaxed),
                    stats.cams.load(Relaxed), stats.denms.load(Relaxed), stats.cams_sent.load(Relaxed), stats.denms_repeated.load(Relaxed)
                );
                Ok(())
            })
        }
        Command::Check { config } => check(&config),
        Command::Kpi { log, vehicle, format, plot } => {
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
        Command::Campaign { scenarios, seed, config, json, out, replay, index, threads } => {
            campaign(scenarios, seed, config, json, out, replay, index, threads)
        }
        Command::Sumo {
            site,
            demand,
            seeds,
            first_seed,
            duration_s,
            side_veh_h,
            connected,
            ignore_share,
            visibility_m,
            out,
            json,
            threads,
            log,
            tau_th_s,
            zod_length_m,
        } => {
            let mut cfg = moderator::config::RobotConfig::load(&site)?;
            for (flag, v, key) in [
                ("tau-th-s", tau_th_s, &mut cfg.decision.tau_th_s),
                ("zod-length-m", zod_length_m, &mut cfg.map.zod_length_m),
            ] {
                if let Some(v) = v {
                    if !(v > 0.0 && v.is_finite()) {
                        return Err(anyhow!("--{flag} {v}: must be positive"));
                    }
                    *key = v;
                }
            }
            let bad = |k: &str, v: f64, why: &str| Err(anyhow!("--{k} {v}: {why}"));
            if let Some(d) = demand.iter().find(|d| !(**d > 0.0 && **d <= 3600.0)) {
                return bad("demand", *d, "each level must be within (0, 3600] vehicles per hour");
            }
            if !(duration_s >= 10.0 && duration_s.is_finite()) {
                return bad("duration-s", duration_s, "must be at least 10 s");
            }
            if !(0.0..=3600.0).contains(&side_veh_h) {
                return bad("side-veh-h", side_veh_h, "must be within [0, 3600]");
            }
            if !(0.0..=1.0).contains(&connected) {
                return bad("connected", connected, "is a share within [0, 1]");
            }
            if !(0.0..=1.0).contains(&ignore_share) {
                return bad("ignore-share", ignore_share, "is a share within [0, 1]");
            }
            if seeds == 0 {
                return Err(anyhow!("--seeds 0: at least one seed"));
            }
            std::fs::create_dir_all(&out).with_context(|| format!("--out {}", out.display()))?;
            let threads = threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
            let o = simulation::sumo::SumoOptions {
                demands_veh_h: demand,
                seeds,
                first_seed,
                duration_s,
                side_veh_h,
                connected_share: connected,
                ignore_share,
                visibility_m,
                threads,
                log,
            };
            let r = simulation::sumo::run_site(&cfg, &site, &o, &out)?;
            std::fs::write(out.join("sumo.json"), serde_json::to_string_pretty(&r)?)?;
            std::fs::write(out.join("REPORT.md"), simulation::sumo::markdown(&r))?;
            simulation::sumo::plot(&r, &out.join("sumo.png"))?;
            if let Some(w) = &r.worst {
                std::fs::write(
                    out.join("worst.json"),
                    serde_json::to_string_pretty(&serde_json::json!({
                        "run": w, "files": simulation::sumo::run_dir(&out, w),
                        "replay": format!("moderator sumo --site {} --demand {} --first-seed {} --seeds 1 --duration-s {} --side-veh-h {} --connected {} --ignore-share {} --visibility-m {} --tau-th-s {} --zod-length-m {} --log", site.display(), w.demand_veh_h, w.seed, w.duration_s, w.side_veh_h, w.connected_share, w.ignore_share, visibility_m, r.tau_th_s, r.zod_length_m),
                    }))?,
                )?;
            }
            if json {
                println!("{}", serde_json::to_string(&r)?);
            } else {
                print!("{}", simulation::sumo::markdown(&r));
            }
            Ok(())
        }
        Command::Simulate { scenario, out, json, realtime, gesture_sink, mqtt, merge_to } => {
            let s = simulate::Scenario::load(&scenario)?;
            std::fs::create_dir_all(&out)?;
            let gesture_sink =
                gesture_sink.map(|g| g.parse()).transpose().map_err(|e: String| anyhow!("--gesture-sink: {e}"))?;
            let merge_to =
                merge_to.map(|u| v2x::link::parse_udp_url(&u)).transpose().map_err(|e| anyhow!("--merge-to: {e}"))?;
            let r = simulate::run_with(&s, &out, &simulate::SimOptions { realtime, gesture_sink, mqtt, merge_to })?;
            if json {
                println!(
                    "{}",
                    serde_json::json!({
                        "kpis": r.kpis, "zod_intervals": r.zod_intervals, "stop_intervals": r.stop_intervals,
                        "denm_heard_by_car_via": r.denm_heard_by_car_via,
                        "gestures_delivered": r.gestures_delivered,
                    })
                );
            } else {
                print!("{}", kpi::markdown(&r.kpis));
                println!("\nZoD intervals (s): {:?}\nSTOP intervals (s): {:?}", r.zod_intervals, r.stop_intervals);
                let via_robot = r.denm_heard_by_car_via.iter().filter(|v| **v == "robot").count();
                println!(
                    "DENMs heard by the car: {} via the robot, {} directly from the RSU",
                    via_robot,
                    r.denm_heard_by_car_via.len() - via_robot
                );
                println!("geometry: car starts {:.1} m and ends {:.1} m from the robot; RSU {:.1} m from the robot, {:.1} m from the car's start",
                    r.car_start_distance_m, r.car_end_distance_m, r.rsu_distance_from_robot_m, r.rsu_distance_from_car_start_m);
                println!("log {}, plot {}", out.join("moderator.jsonl").display(), out.join("timeline.png").display());
            }
            Ok(())
        }
    }
}
