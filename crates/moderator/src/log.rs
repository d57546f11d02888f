//! The moderator's log: one JSON line L(t) per decision cycle, with what was received and sent
//! since the last one. One set of types serves the writer ([`LogWriter`], used by the live
//! loop) and the reader ([`read_log`], used by `moderator kpi` and the simulator), so the two
//! cannot drift apart.

use std::io::Write;
use std::path::Path;

use anyhow::{anyhow, Context};
use serde::{Deserialize, Serialize};

use crate::decision::{Decision, State};
use crate::repeater::Taken;
use crate::world::{FusedObject, Refused, ZoneOfDanger};

/// One decision cycle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogLine {
    /// Wall-clock time of the cycle, Unix ms.
    pub t_ms: u64,
    /// Seconds since the moderator started.
    pub t_s: f64,
    pub state: State,
    pub decision: Decision,
    pub reason: String,
    /// Whether a merge was signalled this cycle.
    pub merge: bool,
    /// Seconds since the last CPM arrived (null = never).
    pub cpm_age_s: Option<f64>,
    pub zod: ZoneOfDanger,
    pub objects: Vec<FusedObject>,
    pub rx: Vec<RxEvent>,
    pub tx: Vec<TxEvent>,
    /// Why the robot's own pose is the standby point this cycle (absent = a live pose, or no
    /// pose feed configured).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose_fallback: Option<String>,
    /// The horizon of this cycle's merge request and what it is made of (absent = no request).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub horizon: Option<crate::manoeuvre::Horizon>,
}

/// The path a received message came by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Via {
    /// The OBU (ITS-G5 radio).
    #[default]
    Obu,
    /// The MQTT broker (the city backend / cellular V2X).
    Mqtt,
}

impl Via {
    pub fn as_str(self) -> &'static str {
        match self {
            Via::Obu => "obu",
            Via::Mqtt => "mqtt",
        }
    }
}

/// A message received since the last cycle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type")]
pub enum RxEvent {
    #[serde(rename = "CPM")]
    Cpm {
        station: u32,
        t_rx_ms: u64,
        /// Which path delivered it (the first of both, when it came by both).
        #[serde(default)]
        via: Via,
        ref_ms: u64,
        objects: usize,
        /// Objects refused by their measurement time (too old or in the future).
        #[serde(default, skip_serializing_if = "is_zero")]
        refused: usize,
    },
    #[serde(rename = "CAM")]
    Cam {
        station: u32,
        t_rx_ms: u64,
        /// Which path delivered it (the first of both, when it came by both).
        #[serde(default)]
        via: Via,
        gdt: u16,
        /// WGS84 degrees; null when the CAM said "unavailable".
        lat: Option<f64>,
        lon: Option<f64>,
        speed_mps: Option<f64>,
        heading_deg: Option<f64>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        refused: Option<Refused>,
    },
    #[serde(rename = "DENM")]
    Denm {
        station: u32,
        t_rx_ms: u64,
        /// Which path delivered it (the first of both, when it came by both).
        #[serde(default)]
        via: Via,
        /// actionId: (originating station, sequence number).
        action: (u32, u16),
        cause: Option<(u8, u8)>,
        /// What the repeater made of it (null when repeating is off).
        repeater: Option<Taken>,
    },
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

/// A message sent since the last cycle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type")]
pub enum TxEvent {
    #[serde(rename = "CAM")]
    Cam { t_ms: u64, gdt: u16 },
    #[serde(rename = "DENM")]
    Denm { t_ms: u64, bytes: usize },
}

/// Writes log lines to a file or stdout, flushing each, reusing one line buffer.
pub struct LogWriter {
    out: Box<dyn Write + Send>,
    line: Vec<u8>,
}

impl LogWriter {
    /// `-` is standard output.
    pub fn create(target: &str, resolved: &Path) -> anyhow::Result<Self> {
        let out: Box<dyn Write + Send> = if target == "-" {
            Box::new(std::io::stdout())
        } else {
            Box::new(std::io::BufWriter::new(
                std::fs::File::create(resolved).with_context(|| format!("log.path {target}"))?,
            ))
        };
        Ok(Self { out, line: Vec::with_capacity(4096) })
    }

    pub fn write(&mut self, l: &LogLine) -> std::io::Result<()> {
        self.line.clear();
        serde_json::to_writer(&mut self.line, l).map_err(std::io::Error::other)?;
        self.line.push(b'\n');
        self.out.write_all(&self.line)?;
        self.out.flush()
    }
}

/// Reads a log; an error names the file and the line.
pub fn read_log(path: &Path) -> anyhow::Result<Vec<LogLine>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("log {}", path.display()))?;
    parse_log(&text, path)
}

pub fn parse_log(text: &str, path: &Path) -> anyhow::Result<Vec<LogLine>> {
    let mut lines = Vec::new();
    for (i, l) in text.lines().enumerate() {
        if l.trim().is_empty() {
            continue;
        }
        lines.push(serde_json::from_str::<LogLine>(l).map_err(|e| anyhow!("log {}:{}: {e}", path.display(), i + 1))?);
    }
    Ok(lines)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::ObjectKey;

    #[test]
    fn a_line_round_trips_and_bad_lines_are_named() {
        let line = LogLine {
            t_ms: 5,
            t_s: 0.1,
            state: State::Danger,
            decision: Decision::Stop,
            reason: "r".into(),
            merge: true,
            cpm_age_s: None,
            zod: ZoneOfDanger::around(0.0, 50.0),
            objects: vec![FusedObject {
                key: ObjectKey::Camera { pole: 1, object_id: 2 },
                x_m: 1.0,
                v_mps: Some(-2.0),
                t_enter_s: Some(0.0),
                t_exit_s: None,
                inside: true,
                hypothesis: false,
                conflict_direction: None,
            }],
            rx: vec![
                RxEvent::Cpm { station: 1, t_rx_ms: 4, via: Via::Obu, ref_ms: 3, objects: 1, refused: 0 },
                RxEvent::Cam {
                    station: 9,
                    t_rx_ms: 4,
                    via: Via::Obu,
                    gdt: 7,
                    lat: None,
                    lon: Some(10.0),
                    speed_mps: Some(3.0),
                    heading_deg: None,
                    refused: Some(Refused::TooOld),
                },
                RxEvent::Denm {
                    station: 3,
                    t_rx_ms: 4,
                    via: Via::Obu,
                    action: (3, 1),
                    cause: Some((3, 0)),
                    repeater: Some(Taken::New),
                },
            ],
            tx: vec![TxEvent::Cam { t_ms: 5, gdt: 9 }, TxEvent::Denm { t_ms: 5, bytes: 60 }],
            pose_fallback: None,
            horizon: None,
        };
        let text = serde_json::to_string(&line).unwrap();
        // The unlimited ZoD width is written as null and read back as ±∞.
        assert!(
            text.contains(r#""lateral_min_m":null"#)
                && text.contains(r#""type":"CPM""#)
                && text.contains(r#""source":"camera""#),
            "{text}"
        );
        let back = parse_log(&format!("{text}\n\n{text}\n"), Path::new("m.jsonl")).unwrap();
        assert_eq!(back, vec![line.clone(), line]);
        let e = parse_log(&format!("{text}\n{{\"t_ms\": 1}}\n"), Path::new("m.jsonl")).unwrap_err().to_string();
        assert!(e.contains("m.jsonl:2") && e.contains("t_s"), "{e}");
    }
}
