//! The merge signal: a local road user at the side-road gate wants to merge. Sent by polecam
//! when it runs on the robot's head camera (`[merge]`), read by the moderator (`[merge]
//! listen`), and written by the simulator — one type, so the three cannot disagree.
//!
//! Wire format: one UDP datagram of JSON, `{"merge": true, "camera": "gate", "track_id": 12,
//! "t_unix_ms": 1797206400123}`; only `merge` is required. Silence means no merge: the receiver
//! holds a `true` for a short time and then lets it lapse.

use serde::{Deserialize, Serialize};

use crate::V2xError;

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct MergeSignal {
    pub merge: bool,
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
        Self { merge, camera: None, track_id: None, t_unix_ms: None }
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
        let s = MergeSignal { merge: true, camera: Some("gate".into()), track_id: Some(3), t_unix_ms: Some(5) };
        let mut buf = Vec::new();
        s.write_datagram(&mut buf);
        assert_eq!(std::str::from_utf8(&buf).unwrap(), r#"{"merge":true,"camera":"gate","track_id":3,"t_unix_ms":5}"#);
        assert_eq!(MergeSignal::parse(&buf).unwrap(), s);
        assert_eq!(MergeSignal::parse(br#"{"merge": false}"#).unwrap(), MergeSignal::bare(false));
        assert!(MergeSignal::parse(br#"{"merge": "yes"}"#).unwrap_err().to_string().contains("merge signal"));
        assert!(MergeSignal::parse(b"\xff").is_err());
    }
}
