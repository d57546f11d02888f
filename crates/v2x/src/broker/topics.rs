//! The topic scheme (the table in the module docs): names for each message kind, station
//! and tile, the area filters a subscriber takes, and parsing a received topic back.

use super::*;

/// The topic names of [the scheme](self).
#[derive(Debug, Clone)]
pub struct Topics {
    pub prefix: String,
    pub zoom: u8,
}

/// A message kind's topic level.
pub fn kind_level(kind: MessageKind) -> &'static str {
    match kind {
        MessageKind::Cpm => "cpm",
        MessageKind::Cam => "cam",
        MessageKind::Denm => "denm",
    }
}

/// The QoS of a message kind: DENMs (warnings) are delivered at least once, the periodic
/// CAM/CPM at most once (the next one follows within 100 ms–1 s anyway).
pub fn kind_qos(kind: MessageKind) -> Qos {
    match kind {
        MessageKind::Denm => Qos::AtLeastOnce,
        MessageKind::Cam | MessageKind::Cpm => Qos::AtMostOnce,
    }
}

impl Topics {
    pub fn tile(&self, lat_deg: f64, lon_deg: f64) -> String {
        tile::topic_levels(&tile::quadkey(lat_deg, lon_deg, self.zoom))
    }

    /// Where a sender at (lat, lon) publishes a message of `kind`.
    pub fn message(&self, kind: MessageKind, lat_deg: f64, lon_deg: f64, station_id: u32) -> String {
        format!("{}/{}/{}/{station_id}", self.prefix, kind_level(kind), self.tile(lat_deg, lon_deg))
    }

    pub fn json(&self, kind: MessageKind, lat_deg: f64, lon_deg: f64, station_id: u32) -> String {
        format!("{}/json/{}/{}/{station_id}", self.prefix, kind_level(kind), self.tile(lat_deg, lon_deg))
    }

    pub fn health(&self, lat_deg: f64, lon_deg: f64, station_id: u32) -> String {
        format!("{}/health/{}/{station_id}", self.prefix, self.tile(lat_deg, lon_deg))
    }

    pub fn moderator_state(&self, station_id: u32) -> String {
        format!("{}/moderator/{station_id}/state", self.prefix)
    }

    pub fn moderator_gesture(&self, station_id: u32) -> String {
        format!("{}/moderator/{station_id}/gesture", self.prefix)
    }

    /// One wildcard filter per (kind, tile key): everything of that kind sent from inside.
    pub fn area_filters(&self, kinds: &[MessageKind], quadkeys: &[String]) -> Vec<String> {
        kinds
            .iter()
            .flat_map(|k| {
                quadkeys.iter().map(move |q| format!("{}/{}/{}/#", self.prefix, kind_level(*k), tile::topic_levels(q)))
            })
            .collect()
    }

    /// The kind and sender of a message topic (`<prefix>/<kind>/<tile…>/<station>`); `None`
    /// for anything else (JSON, health, other prefixes).
    pub fn parse(&self, topic: &str) -> Option<(MessageKind, u32)> {
        let rest = topic.strip_prefix(&self.prefix)?.strip_prefix('/')?;
        let (kind, rest) = rest.split_once('/')?;
        let kind = match kind {
            "cpm" => MessageKind::Cpm,
            "cam" => MessageKind::Cam,
            "denm" => MessageKind::Denm,
            _ => return None,
        };
        let (tile, station) = rest.rsplit_once('/')?;
        if !tile.split('/').all(|d| matches!(d, "0" | "1" | "2" | "3")) {
            return None;
        }
        Some((kind, station.parse().ok()?))
    }
}
