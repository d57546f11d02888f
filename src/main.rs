//! The `polecam` command line: a thin shell over the tools in [`commands`] and the calibration
//! wizard (crate `calibration`); the pole's runtime is the library crate `polecam`.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod commands;

use commands::{bench, check, detect, listen, model, pki, replay, run, soak};

#[derive(Parser)]
#[command(
    name = "polecam",
    version,
    about = "Roadside perception appliance: cameras → YOLO → tracks → distance/speed → ETSI CPM"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Detect objects in one image (letterboxed to the model's input size).
    Detect(detect::Args),
    /// Run the pipeline on the configured cameras.
    Run(run::Args),
    /// Re-run a recording's detections through tracker, estimators and CPM scheduler and
    /// rebuild its CPMs byte for byte.
    Replay(replay::Args),
    /// Check config, calibrations, sources, model, runtime library and endpoints; exit 1 on
    /// any problem.
    Check(check::Args),
    /// Measure the pipeline against its inference-only ceiling (see bench/README.md).
    Bench(bench::Args),
    /// Loop the recordings for a long accelerated run and check that memory, file
    /// descriptors, queues, tracker and object table stay flat.
    Soak(soak::Args),
    /// Listen for CAM/DENM/CPM datagrams in any framing and print one JSON line each.
    Listen(listen::Args),
    /// Calibrate a camera from GPS points: pixels given, found automatically in a video, or
    /// clicked on a local web page.
    Calibrate(calibration::Args),
    /// Print the distance the pipeline assigns to a bottom-centre pixel.
    Distance(calibration::DistanceArgs),
    /// A site's test PKI for TS 103 097 signing (root → AA → pole and robot tickets).
    Pki(pki::Args),
    /// A site's models: INT8 from its own footage (`quantize`), candidates compared on real
    /// footage and the ground-truth bench (`evaluate`).
    Model(model::Args),
}

fn main() -> ExitCode {
    // ONNX Runtime 1.32 writes a usage cache under ~/.cache on every run unless this is set.
    if std::env::var_os("ORT_DISABLE_TELEMETRY").is_none() {
        // SAFETY: the first statement of `main`, before this process starts any thread, so
        // nothing can read the environment concurrently.
        unsafe { std::env::set_var("ORT_DISABLE_TELEMETRY", "1") };
    }
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        .init();
    let result = match Cli::parse().command {
        Command::Detect(a) => detect::run(a),
        Command::Run(a) => run::run(a),
        Command::Replay(a) => replay::run(a),
        Command::Check(a) => check::run(a),
        Command::Bench(a) => bench::run_command(a),
        Command::Soak(a) => soak::run_command(a),
        Command::Listen(a) => listen::run(a),
        Command::Calibrate(a) => calibration::run(a),
        Command::Distance(a) => calibration::distance(a),
        Command::Pki(a) => pki::run(a),
        Command::Model(a) => model::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
