//! What several live-loop tests share: a moderator started from config text, and a car's CAM.

use std::path::Path;

use v2x::framing::{frame_into, Framing, GnSource, MessageKind};
use v2x::{GeoPosition, TimestampIts};

pub type Running = (
    tokio::sync::watch::Sender<bool>,
    tokio::task::JoinHandle<anyhow::Result<std::sync::Arc<moderator::telemetry::ModeratorStats>>>,
);

/// Writes `config` to `dir/robot.toml` and runs the moderator on it (stop with the sender).
pub fn start(dir: &Path, config: &str) -> Running {
    let path = dir.join("robot.toml");
    std::fs::write(&path, config).unwrap();
    let cfg = moderator::config::RobotConfig::load(&path).unwrap();
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    (stop_tx, tokio::spawn(moderator::runner::run(cfg, stop_rx)))
}

/// The GN packet of a CAM from car 77 on the demo road, generated now.
pub fn car_cam_gn(out: &mut Vec<u8>) {
    let mut car = v2x::cam::sample_cam();
    car.station_id = 77;
    let src = GnSource::new(77, 5, GeoPosition::new(52.26707, 10.519));
    frame_into(
        out,
        Framing::Gn,
        MessageKind::Cam,
        &v2x::cam::encode_cam(&car).unwrap(),
        &src,
        TimestampIts::from_system_time(std::time::SystemTime::now()),
    )
    .unwrap();
}
