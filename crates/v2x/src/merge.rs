//! The merge signal: a local road user at the side-road gate wants to merge. Sent by polecam
//! when it runs on the robot's head camera (`[merge]`), read by the moderator (`[merge]
//! listen`), and written by the simulator — one type, so the three cannot disagree.
//!
//! Wire format: one UDP datagram of JSON, `{"merge": true, "manoeuvre": "right_turn", "camera":
//! "gate", "track_id": 12, "t_unix_ms": 1797206400123}`; only `merge` is required. An absent
//! or unknown `manoeuvre` is taken as the most demanding one the site defines. Silence means no merge: the receiver
//! holds a `true` for a short time and then lets it lapse.

use serde::{Deserialize, Serialize};

use crate::V2xError;

/// What the merging road user is about to do at the gate: it decides which lanes and
/// directions its path crosses (the conflict area) and how long it occupies them (the clearing
/// time). The site's table of both is the moderator's (`moderator::manoeuvre`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Manoeuvre {
    /// Into the near lane, with its traffic (right-hand traffic: a right turn).
    RightTurn,
    /// Across the near lane into the far one (right-hand traffic: a left turn).
    LeftTurn,
    /// Straight across both lanes (a vehicle).
    Crossing,
    PedestrianCrossing,
    CyclistCrossing,
}

impl Manoeuvre {
    pub const ALL: [Manoeuvre; 5] = [
        Manoeuvre::RightTurn,
        Manoeuvre::LeftTurn,
        Manoeuvre::Crossing,
        Manoeuvre::PedestrianCrossing,
        Manoeuvre::CyclistCrossing,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Manoeuvre::RightTurn => "right_turn",
            Manoeuvre::LeftTurn => "left_turn",
            Manoeuvre::Crossing => "crossing",
            Manoeuvre::PedestrianCrossing => "pedestrian_crossing",
            Manoeuvre::CyclistCrossing => "cyclist_crossing",
        }
    }
}

/// A `manoeuvre` this receiver does not know reads as absent (the most demanding), never as
/// a bad datagram: a newer sender must not silence the merge signal itself.
fn lenient_manoeuvre<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<Manoeuvre>, D::Error> {
    let v = Option::<serde_json::Value>::deserialize(d)?;
    Ok(v.and_then(|v| serde_json::from_value(v).ok()))
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct MergeSignal {
    pub merge: bool,
    /// What the road user is about to do; `None` = not known (the most demanding).
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "lenient_manoeuvre")]
    pub manoeuvre: Option<Manoeuvre>,
    /// The camera whose gate ROI saw the road user.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub track_id: Option<u16>,
    /// When the signal was sent (Unix ms).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t_unix_ms: Option<u64>,
}

impl MergeSignal {
    /// A bare `{"merge": value}`.
    pub fn bare(merge: bool) -> Self {
        Self { merge, manoeuvre: None, camera: None, track_id: None, t_unix_ms: None }
    }

    /// Writes the datagram into `out` (cleared first).
    pub fn write_datagram(&self, out: &mut Vec<u8>) {
        out.clear();
        // A struct of plain fields cannot fail to serialise.
        let _ = serde_json::to_writer(out, self);
    }

    /// Parses a received datagram; the error says what was wrong with it.
    pub fn parse(datagram: &[u8]) -> Result<Self, V2xError> {
        serde_json::from_slice(datagram)
            .map_err(|e| V2xError::Decode(format!("merge signal: {e} (expected {{\"merge\": true|false, ...}})")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_errors() {
        let s = MergeSignal {
            merge: true,
            manoeuvre: Some(Manoeuvre::LeftTurn),
            camera: Some("gate".into()),
            track_id: Some(3),
            t_unix_ms: Some(5),
        };
        let mut buf = Vec::new();
        s.write_datagram(&mut buf);
        assert_eq!(
            std::str::from_utf8(&buf).unwrap(),
            r#"{"merge":true,"manoeuvre":"left_turn","camera":"gate","track_id":3,"t_unix_ms":5}"#
        );
        assert_eq!(MergeSignal::parse(&buf).unwrap(), s);
        assert_eq!(MergeSignal::parse(br#"{"merge": false}"#).unwrap(), MergeSignal::bare(false));
        assert!(MergeSignal::parse(br#"{"merge": "yes"}"#).unwrap_err().to_string().contains("merge signal"));
        assert!(MergeSignal::parse(b"\xff").is_err());
        // A manoeuvre this build does not know is "unknown", not a lost merge signal.
        let s = MergeSignal::parse(br#"{"merge": true, "manoeuvre": "u_turn"}"#).unwrap();
        assert_eq!((s.merge, s.manoeuvre), (true, None));
    }
}
