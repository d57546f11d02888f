//! `moderator check --config C`: every problem of the config at once (one FAIL line each),
//! then the ports, the telemetry address and the broker.

use std::path::PathBuf;

use anyhow::anyhow;

use moderator::config::RobotConfig;

#[derive(clap::Args)]
pub struct Args {
    #[arg(long)]
    config: PathBuf,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    check(&a.config)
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
