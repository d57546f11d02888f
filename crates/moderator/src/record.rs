//! The robot's recording and its replay: every input of the decision core as it was taken
//! (each message's UPER bytes with its framing, GN header and security verdict — after the
//! OBU/broker de-duplication —, pose and merge signals) and every cycle's clocks and decision
//! (state, gesture), in order on one MCAP topic; the cycle's log line beside it for Foxglove.
//! `moderator replay FILE.mcap` feeds the same inputs to a fresh [`Moderation`] at the
//! recorded clocks and compares every decision: the core has no clock of its own.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime};

use anyhow::anyhow;
use serde::{Deserialize, Serialize};
use v2x::framing::{Framing, GnInfo, MessageKind};
use v2x::merge::MergeSignal;
use v2x::message::{Received, SecurityStatus};
use v2x::recording::{utc_ns, IncidentHandle, IncidentRecorder, McapSink, Msg, RecordingHandle, RecordingThread};

use crate::config::RobotConfig;
use crate::log::Via;
use crate::merge::{read_merge_replay, MergeState};
use crate::moderation::{Cycle, Moderation};
use crate::pose::PoseSignal;

pub const INPUTS: &str = "/robot/inputs";
pub const LOG: &str = "/robot/log";
pub const SESSION: &str = "/robot/session";

/// What replay needs to rebuild the robot that made the recording.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RobotSession {
    pub config_path: PathBuf,
    pub config_text: String,
}

/// One input of the decision core, or one cycle, with its clocks (`mono_ns` after the
/// recording's origin, which is the core's start).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(tag = "input", rename_all = "snake_case")]
pub enum RecordedInput {
    Message {
        mono_ns: u64,
        utc_ns: u64,
        via: Via,
        kind: MessageKind,
        framing: Framing,
        gn: Option<GnInfo>,
        security: SecurityStatus,
        payload: Vec<u8>,
    },
    Pose {
        mono_ns: u64,
        signal: PoseSignal,
    },
    Merge {
        mono_ns: u64,
        signal: MergeSignal,
    },
    /// A cycle and what it decided: `{"outcome": …, "gesture": …}`.
    Cycle {
        mono_ns: u64,
        utc_ns: u64,
        decision: serde_json::Value,
    },
}

fn decision_of(c: &Cycle) -> serde_json::Value {
    serde_json::json!({ "outcome": c.outcome, "gesture": c.gesture })
}

/// The runner's recorder: every message goes to the recording file and to the incident
/// recorder's ring, whichever are on.
#[derive(Clone)]
pub struct RobotRecorder {
    file: Option<RecordingHandle>,
    incidents: Option<IncidentHandle>,
    start: Instant,
}

/// What the runner closes at its end.
pub struct RobotRecording {
    file: Option<RecordingThread>,
    incidents: Option<IncidentRecorder>,
}

impl RobotRecording {
    pub fn finish(self) -> anyhow::Result<()> {
        if let Some(i) = self.incidents {
            i.finish();
        }
        if let Some(f) = self.file {
            let path = f.finish()?;
            tracing::info!("moderator: recorded {}", path.display());
        }
        Ok(())
    }
}

impl RobotRecorder {
    /// Opens what `[record]` asks for (none: `None`); `start` is the core's start, the
    /// recording's origin.
    pub fn open(cfg: &RobotConfig, start: Instant) -> anyhow::Result<Option<(RobotRecording, Self)>> {
        if cfg.record.path.is_none() && cfg.record.incidents.is_none() {
            return Ok(None);
        }
        let config_text =
            std::fs::read_to_string(&cfg.source_path).map_err(|e| anyhow!("{}: {e}", cfg.source_path.display()))?;
        let config_path = std::fs::canonicalize(&cfg.source_path).unwrap_or_else(|_| cfg.source_path.clone());
        let t = utc_ns(SystemTime::now());
        let session = Msg::json(SESSION, "moderator.Session", t, &RobotSession { config_path, config_text });
        let file = match &cfg.record.path {
            Some(p) => {
                let first = session.clone();
                let path = cfg.resolve(p);
                tracing::info!("moderator: recording every input and decision to {}", path.display());
                Some(RecordingThread::create(
                    &path,
                    "moderator",
                    4096,
                    Box::new(move |s: &mut McapSink| write_msg(s, &first)),
                )?)
            }
            None => None,
        };
        let incidents = match &cfg.record.incidents {
            Some(i) => {
                let dir = cfg.resolve(&i.dir);
                tracing::info!("moderator: incident recorder on ({:.0} s before, {:.0} s after a STOP or a DENM, into {}, ≤ {} bytes)", i.before_s, i.after_s, dir.display(), i.disk_budget_bytes);
                Some(IncidentRecorder::start(i.clone(), dir, vec![session])?)
            }
            None => None,
        };
        let recorder = Self {
            file: file.as_ref().map(|f| f.handle().clone()),
            incidents: incidents.as_ref().map(|i| i.handle().clone()),
            start,
        };
        Ok(Some((RobotRecording { file, incidents }, recorder)))
    }

    fn mono_ns(&self, t: Instant) -> u64 {
        t.saturating_duration_since(self.start).as_nanos() as u64
    }

    fn put(&self, m: Msg) {
        if let Some(f) = &self.file {
            let m = m.clone();
            f.submit(Box::new(move |s: &mut McapSink| write_msg(s, &m)));
        }
        if let Some(i) = &self.incidents {
            i.message(m);
        }
    }

    fn input(&self, log_ns: u64, input: RecordedInput) {
        self.put(Msg::json(INPUTS, "moderator.Input", log_ns, &input));
    }

    /// A message the core takes; a DENM triggers the incident recorder.
    pub fn message(&self, msg: &Received<'_>, via: Via, now: Instant, now_sys: SystemTime) {
        let utc = utc_ns(now_sys);
        let kind = msg.message.kind();
        self.input(
            utc,
            RecordedInput::Message {
                mono_ns: self.mono_ns(now),
                utc_ns: utc,
                via,
                kind,
                framing: msg.framing,
                gn: msg.gn.clone(),
                security: msg.security,
                payload: msg.payload.to_vec(),
            },
        );
        if kind == MessageKind::Denm {
            if let Some(i) = &self.incidents {
                i.trigger("denm");
            }
        }
    }

    pub fn pose(&self, signal: &PoseSignal, now: Instant) {
        self.input(
            utc_ns(SystemTime::now()),
            RecordedInput::Pose { mono_ns: self.mono_ns(now), signal: signal.clone() },
        );
    }

    pub fn merge(&self, signal: &MergeSignal, now: Instant) {
        self.input(
            utc_ns(SystemTime::now()),
            RecordedInput::Merge { mono_ns: self.mono_ns(now), signal: signal.clone() },
        );
    }

    /// A cycle and its decision; a STOP shown triggers the incident recorder.
    pub fn cycle(&self, c: &Cycle, now: Instant, now_sys: SystemTime) {
        let utc = utc_ns(now_sys);
        self.input(utc, RecordedInput::Cycle { mono_ns: self.mono_ns(now), utc_ns: utc, decision: decision_of(c) });
        self.put(Msg::json(LOG, "moderator.LogLine", utc, &c.line));
        if c.gesture.as_ref().is_some_and(|g| g.command == "STOP") {
            if let Some(i) = &self.incidents {
                i.trigger("stop");
            }
        }
    }

    /// The incident recorder (its index for the live view, the operator's trigger).
    pub fn incident_handle(&self) -> Option<&IncidentHandle> {
        self.incidents.as_ref()
    }
}

fn write_msg(s: &mut McapSink, m: &Msg) -> anyhow::Result<usize> {
    s.write(m.topic, m.schema, m.encoding, m.log_ns, m.log_ns, &m.data)
}

/// What a replay found.
#[derive(Debug, Default)]
pub struct ReplayReport {
    pub inputs: usize,
    pub cycles: usize,
    /// Cycles whose decision equals the recorded one.
    pub identical: usize,
    /// The first cycle that differed: (index, recorded, replayed).
    pub first_difference: Option<(usize, serde_json::Value, serde_json::Value)>,
}

/// Re-runs a recording through a fresh decision core; see the module's documentation.
pub fn replay(path: &Path, config: Option<&Path>) -> anyhow::Result<ReplayReport> {
    let (mut session, mut inputs) = (None, Vec::new());
    for (n, (topic, _, _, data)) in v2x::recording::read_messages(path)?.into_iter().enumerate() {
        let bad = |e: serde_json::Error| anyhow!("{}: message {n} on {topic}: {e}", path.display());
        if topic == SESSION {
            session = Some(serde_json::from_slice::<RobotSession>(&data).map_err(bad)?);
        } else if topic == INPUTS {
            inputs.push(serde_json::from_slice::<RecordedInput>(&data).map_err(bad)?);
        }
    }
    let session =
        session.ok_or_else(|| anyhow!("{}: no {SESSION} message: not a moderator recording", path.display()))?;
    let cfg = match config {
        Some(c) => RobotConfig::load(c)?,
        None => RobotConfig::from_toml(&session.config_text, &session.config_path).map_err(|e| {
            anyhow!("the config recorded in {} (from {}): {e}", path.display(), session.config_path.display())
        })?,
    };
    let merge_replay = match &cfg.merge.replay {
        Some(r) => read_merge_replay(&cfg.resolve(r))?,
        None => Vec::new(),
    };
    let merge = MergeState::new(Duration::from_secs_f64(cfg.merge.hold_s), merge_replay);
    let start = Instant::now();
    let at = |ns: u64| start + Duration::from_nanos(ns);
    let mut moderation = Moderation::new(&cfg, merge, start, Arc::new(Default::default()))?;
    let mut report = ReplayReport::default();
    for input in &inputs {
        report.inputs += 1;
        match input {
            RecordedInput::Message { mono_ns, utc_ns, via, kind, framing, gn, security, payload } => {
                let message = v2x::message::decode_message(*kind, payload)
                    .map_err(|e| anyhow!("{}: input {}: {e}", path.display(), report.inputs))?;
                let msg =
                    Received { framing: *framing, gn: gn.clone(), payload, message, signed: None, security: *security };
                moderation.on_message_via(
                    &msg,
                    *via,
                    at(*mono_ns),
                    SystemTime::UNIX_EPOCH + Duration::from_nanos(*utc_ns),
                );
            }
            RecordedInput::Pose { mono_ns, signal } => moderation.on_pose(signal, at(*mono_ns)),
            RecordedInput::Merge { mono_ns, signal } => moderation.on_merge_signal(signal, at(*mono_ns)),
            RecordedInput::Cycle { mono_ns, utc_ns, decision } => {
                let c = moderation.cycle(at(*mono_ns), SystemTime::UNIX_EPOCH + Duration::from_nanos(*utc_ns));
                let replayed = decision_of(c);
                if &replayed == decision {
                    report.identical += 1;
                } else if report.first_difference.is_none() {
                    report.first_difference = Some((report.cycles, decision.clone(), replayed));
                }
                report.cycles += 1;
                moderation.end_cycle();
            }
        }
    }
    Ok(report)
}
