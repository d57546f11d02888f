//! The broker as a second input (and an output) of the moderator.
//!
//! **Which tiles.** The robot needs every message about road users that may reach the Zone of
//! Danger within the decision horizon: a vehicle at up to [`APPROACH_SPEED_MPS`] covers
//! τ_th × that speed before it arrives, and the pole or car that sends about it may stand
//! another `mqtt.margin_m` away (a pole reports up to its cameras' range from itself). So
//! the area is a square around the robot with half-side ZoD half-length + τ_th × 36 m/s +
//! margin (5 s, 25 m, 150 m: 355 m), and the subscriptions are the quadkey tiles at
//! `mqtt.tile_zoom` that cover it, complete sibling sets merged into their parent (9 or fewer
//! wildcards at zoom 16), for CPM, CAM and DENM (DENM at QoS 1).
//!
//! **Used once.** When the OBU and the broker both deliver a message, the first arrival is
//! used and the later one dropped (counted per path), by its identity: station id plus
//! the CPM's reference time and segment, the CAM's generation delta time, or the DENM's
//! action id and reference time, remembered for [`DEDUP_WINDOW`].

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use v2x::framing::MessageKind;
use v2x::message::V2xMessage;

use crate::config::RobotConfig;
use crate::log::Via;

/// The fastest approach the subscription area allows for (130 km/h).
pub const APPROACH_SPEED_MPS: f64 = 36.0;
/// At most this many tiles (a zoom too fine for the area is a config error).
pub const MAX_TILES: usize = 256;
/// How long a message's identity is remembered. Longer than the two paths' latency
/// difference (MQTT p99 on loopback ≪ 100 ms), shorter than a DENM's repetition interval
/// of the same content would matter.
pub const DEDUP_WINDOW: Duration = Duration::from_millis(500);

/// Half the side of the square the robot subscribes to, metres: what reaches the zone within
/// the longest horizon a request can have here.
pub fn area_half_side_m(cfg: &RobotConfig) -> f64 {
    cfg.map.zod_length_m / 2.0 + cfg.longest_horizon_s() * APPROACH_SPEED_MPS + cfg.mqtt.margin_m
}

/// The quadkeys that cover the robot's area.
pub fn subscription_tiles(cfg: &RobotConfig) -> Result<Vec<String>, String> {
    let (lat, lon) = (cfg.map.robot[0], cfg.map.robot[1]);
    let frame = v2x::geo::LocalFrame::new(lat, lon);
    let h = area_half_side_m(cfg);
    let (south, west) = frame.to_wgs84(-h, -h);
    let (north, east) = frame.to_wgs84(h, h);
    v2x::tile::tiles_covering(south, west, north, east, cfg.mqtt.tile_zoom, MAX_TILES).ok_or_else(|| {
        format!(
            "mqtt.tile_zoom {}: a {:.0} m square needs more than {MAX_TILES} tiles; choose a coarser zoom",
            cfg.mqtt.tile_zoom,
            2.0 * h
        )
    })
}

/// The subscriptions: (filter, QoS) per kind and tile.
pub fn subscriptions(cfg: &RobotConfig) -> Result<Vec<(String, v2x::broker::Qos)>, String> {
    let tiles = subscription_tiles(cfg)?;
    let topics = cfg.mqtt.topics();
    let mut out = Vec::new();
    for kind in [MessageKind::Cpm, MessageKind::Cam, MessageKind::Denm] {
        for f in topics.area_filters(&[kind], &tiles) {
            out.push((f, v2x::broker::kind_qos(kind)));
        }
    }
    Ok(out)
}

/// A message's identity across the two paths.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MessageKey {
    kind: MessageKind,
    station: u32,
    time: u64,
    detail: u32,
}

impl MessageKey {
    pub fn of(m: &V2xMessage) -> Self {
        match m {
            V2xMessage::Cpm { cpm, .. } => Self {
                kind: MessageKind::Cpm,
                station: cpm.station_id,
                time: cpm.reference_time.0,
                detail: cpm.segment.map_or(0, |s| u32::from(s.0)),
            },
            V2xMessage::Cam { cam } => Self {
                kind: MessageKind::Cam,
                station: cam.station_id,
                time: u64::from(cam.generation_delta_time),
                detail: 0,
            },
            V2xMessage::Denm { denm } => Self {
                kind: MessageKind::Denm,
                station: denm.station_id,
                time: denm.reference_time.0,
                detail: (denm.action_id.originating_station_id.rotate_left(16))
                    ^ u32::from(denm.action_id.sequence_number),
            },
        }
    }
}

/// The recent identities and the path each came by first.
#[derive(Debug, Default)]
pub struct Dedup {
    recent: VecDeque<(Instant, MessageKey, Via)>,
}

/// How many identities are held at most (5 Hz CPMs of dozens of poles and cars in 0.5 s).
const DEDUP_CAPACITY: usize = 4_096;

impl Dedup {
    /// `None` when the message is new (remembered now); otherwise the path it came by first.
    pub fn seen(&mut self, key: MessageKey, via: Via, now: Instant) -> Option<Via> {
        while self.recent.front().is_some_and(|(t, _, _)| now.saturating_duration_since(*t) > DEDUP_WINDOW) {
            self.recent.pop_front();
        }
        if let Some((_, _, first)) = self.recent.iter().find(|(_, k, _)| *k == key) {
            return Some(*first);
        }
        if self.recent.len() >= DEDUP_CAPACITY {
            self.recent.pop_front();
        }
        self.recent.push_back((now, key, via));
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_message_is_used_once_within_the_window() {
        let mut d = Dedup::default();
        let t0 = Instant::now();
        let k = MessageKey { kind: MessageKind::Cpm, station: 7, time: 1000, detail: 0 };
        assert_eq!(d.seen(k, Via::Mqtt, t0), None);
        assert_eq!(d.seen(k, Via::Obu, t0 + Duration::from_millis(30)), Some(Via::Mqtt));
        let other = MessageKey { time: 1200, ..k };
        assert_eq!(d.seen(other, Via::Obu, t0 + Duration::from_millis(40)), None);
        // After the window the same identity is new again (a later repetition).
        assert_eq!(d.seen(k, Via::Obu, t0 + Duration::from_millis(600)), None);
    }

    #[test]
    fn the_robot_subscribes_to_a_few_tiles_around_the_zone_of_danger() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/robot.toml");
        let mut cfg = RobotConfig::load(&path).unwrap();
        cfg.mqtt.url = Some("mqtt://127.0.0.1:1883".into());
        let tiles = subscription_tiles(&cfg).unwrap();
        // The longest horizon (a pedestrian crossing from standby, 11.3 s) at 130 km/h: ~430 m.
        assert!(!tiles.is_empty() && tiles.len() <= 16, "{tiles:?}");
        // The robot's own tile is inside one of them, and so is a point 300 m east of it.
        let (lat, lon) = (cfg.map.robot[0], cfg.map.robot[1]);
        let (la, lo) = v2x::geo::LocalFrame::new(lat, lon).to_wgs84(300.0, 0.0);
        for (a, b) in [(lat, lon), (la, lo)] {
            let q = v2x::tile::quadkey(a, b, cfg.mqtt.tile_zoom);
            assert!(tiles.iter().any(|t| q.starts_with(t.as_str())), "{q} not under {tiles:?}");
        }
        let subs = subscriptions(&cfg).unwrap();
        assert_eq!(subs.len(), 3 * tiles.len());
        assert!(subs
            .iter()
            .any(|(f, q)| f.starts_with("its/v1/denm/") && f.ends_with("/#") && *q == v2x::broker::Qos::AtLeastOnce));
        cfg.mqtt.tile_zoom = 23;
        assert!(subscription_tiles(&cfg).unwrap_err().contains("coarser zoom"));
    }
}
