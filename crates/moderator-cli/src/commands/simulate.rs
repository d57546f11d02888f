//! `moderator simulate`: the seed paper's V2X experiment in virtual time (or paced to the wall
//! clock).

use std::path::PathBuf;

use anyhow::anyhow;
use simulation::{kpi, simulate};

#[derive(clap::Args)]
pub struct Args {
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
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let Args { scenario, out, json, realtime, gesture_sink, mqtt, merge_to } = a;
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
