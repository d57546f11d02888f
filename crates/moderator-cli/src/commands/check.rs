//! `moderator check --config C`: every problem of the config at once (one FAIL line each),
//! then the ports, the telemetry address and the broker.

use std::path::PathBuf;

use anyhow::anyhow;

use moderator::config::RobotConfig;

#[derive(clap::Args)]
pub struct Args {
    #[arg(long)]
    config: PathBuf,
    /// Print only the robot's effective envelope and horizons as one JSON object (what an
    /// independent oracle, bench/chain/run.py, reads instead of copying constants).
    #[arg(long)]
    envelope_json: bool,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    if a.envelope_json {
        return envelope_json(&a.config);
    }
    check(&a.config)
}

/// The effective envelope: the cap, every class's bounds, every manoeuvre's clearing time,
/// directions and horizon (in place and from standby), the decision's timing.
fn envelope_json(config: &std::path::Path) -> anyhow::Result<()> {
    let cfg = RobotConfig::load(config)?;
    let m = cfg.manoeuvres().map_err(|e| anyhow!(e))?;
    let fin = |v: f64| if v.is_finite() { serde_json::json!(v) } else { serde_json::json!("inf") };
    let classes: serde_json::Map<String, serde_json::Value> = moderator::zone::ThreatClass::ALL
        .iter()
        .zip(cfg.envelope.classes().iter())
        .map(|(c, b)| {
            (
                c.name().to_string(),
                serde_json::json!({
                    "max_accel_mps2": b.max_accel_mps2,
                    "max_specific_power_w_per_kg": fin(b.max_specific_power_w_per_kg),
                    "max_jerk_mps3": fin(b.max_jerk_mps3),
                    "max_speed_mps": fin(b.max_speed_mps),
                }),
            )
        })
        .collect();
    let d = &cfg.decision;
    let manoeuvre = |a: moderator::manoeuvre::ConflictArea| {
        let directions: Vec<i8> = [a.directions.increasing.then_some(1), a.directions.decreasing.then_some(-1)]
            .into_iter()
            .flatten()
            .collect();
        serde_json::json!({
            "clearing_s": a.clearing_s,
            "directions": directions,
            "horizon_in_place_s": a.clearing_s + d.gesture_s,
            "horizon_from_standby_s": a.clearing_s + d.gesture_s + d.standby_to_block_s,
        })
    };
    let mut manoeuvres: serde_json::Map<String, serde_json::Value> = moderator::manoeuvre::Manoeuvre::ALL
        .iter()
        .map(|&k| (k.name().to_string(), manoeuvre(m.area(Some(k)))))
        .collect();
    manoeuvres.insert("unknown".into(), manoeuvre(m.area(None)));
    println!(
        "{}",
        serde_json::json!({
            "speed_cap_mps": cfg.fusion.max_speed_mps(),
            "max_decel_mps2": cfg.fusion.max_decel_mps2,
            "classes": classes,
            "manoeuvres": manoeuvres,
            "near_lane_direction": m.near_lane_direction(),
            "standby_to_block_s": d.standby_to_block_s,
            "gesture_s": d.gesture_s,
            "stay_in_place_s": d.stay_in_place_s,
            "false_stop_margin_s": 2.0,
        })
    );
    Ok(())
}

fn fmt_bound(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.1}")
    } else {
        "inf".into()
    }
}

/// An approach by the compass direction its traffic comes from: the traffic of direction +1
/// (along the road line) comes from before the zone.
fn approach_name(dir: i8, line_direction: (f64, f64)) -> String {
    let (e, n) = line_direction;
    // Where that traffic comes from: against its direction of travel.
    let (fe, fn_) = if dir > 0 { (-e, -n) } else { (e, n) };
    let bearing = fe.atan2(fn_).to_degrees().rem_euclid(360.0);
    let names = ["north", "north-east", "east", "south-east", "south", "south-west", "west", "north-west"];
    let compass = names[((bearing + 22.5) / 45.0) as usize % 8];
    format!("from the {compass} ({} the zone along the road line)", if dir > 0 { "before" } else { "after" })
}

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
    println!("horizons: {}", moderator::manoeuvre::describe(&cfg.manoeuvre, &cfg.placement()));
    let cap = cfg.fusion.max_speed_mps();
    println!(
        "envelope: speed cap {:.1} m/s ({} km/h x {}; also the speed of an object of unknown speed and of a road user beyond what the poles perceive); per class, the most acceleration (m/s2), power per mass (W/kg), jerk (m/s3) and own top speed (m/s):",
        cap, cfg.fusion.speed_limit_kmh, cfg.fusion.speed_limit_factor
    );
    let classes = cfg.envelope.classes();
    for (c, b) in moderator::zone::ThreatClass::ALL.iter().zip(classes.iter()) {
        println!(
            "  {:<14} accel {:>4.1}  power {:>5}  jerk {:>5}  top {:>5}",
            c.name(),
            b.max_accel_mps2,
            fmt_bound(b.max_specific_power_w_per_kg),
            fmt_bound(b.max_jerk_mps3),
            fmt_bound(b.max_speed_mps.min(cap))
        );
    }
    let needs = cfg.approach_needs().map_err(|e| anyhow!(e))?;
    let stated = cfg.stated_coverage().map_err(|e| anyhow!(e))?;
    for (i, (dir, need_m, horizon_s)) in needs.iter().enumerate() {
        let name = approach_name(*dir, on.direction);
        match &stated {
            Some(c) if c[i].perceived_m + 1e-6 < *need_m => println!(
                "WARN approach {name}: the poles state {:.0} m beyond the zone, the horizon and the envelope need {:.0} m ({:.1} s at {:.1} m/s): every merge that crosses this direction sees STOP",
                c[i].perceived_m, need_m, horizon_s, cap
            ),
            Some(c) => println!(
                "approach {name}: the poles state {:.0} m beyond the zone; the horizon and the envelope need {:.0} m ({:.1} s at {:.1} m/s)",
                c[i].perceived_m, need_m, horizon_s, cap
            ),
            None => println!(
                "approach {name}: the horizon and the envelope need {:.0} m perceived beyond the zone ({:.1} s at {:.1} m/s); no [[map.poles]] listed to compare (the running robot uses what their CPMs state)",
                need_m, horizon_s, cap
            ),
        }
    }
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
