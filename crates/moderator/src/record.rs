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
use v2x::recording::{utc_ns, McapSink, RecordingHandle, RecordingThread};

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
    Message { mono_ns: u64, utc_ns: u64, via: Via, kind: MessageKind, framing: Framing, gn: Option<GnInfo>, security: SecurityStatus, payload: Vec<u8> },
    Pose { mono_ns: u64, signal: PoseSignal },
    Merge { mono_ns: u64, signal: MergeSignal },
    /// A cycle and what it decided: `{"outcome": …, "gesture": …}`.
    Cycle { mono_ns: u64, utc_ns: u64, decision: serde_json::Value },
}

fn decision_of(c: &Cycle) -> serde_json::Value {
    serde_json::json!({ "outcome": c.outcome, "gesture": c.gesture })
}

/// The runner's recorder.
#[derive(Clone)]
pub struct RobotRecorder {
    handle: RecordingHandle,
    start: Instant,
}

impl RobotRecorder {
    /// Creates the file; `start` is the core's start (the recording's origin).
    pub fn create(path: &Path, cfg: &RobotConfig, start: Instant) -> anyhow::Result<(RecordingThread, Self)> {
        let config_text = std::fs::read_to_string(&cfg.source_path).map_err(|e| anyhow!("{}: {e}", cfg.source_path.display()))?;
        let config_path = std::fs::canonicalize(&cfg.source_path).unwrap_or_else(|_| cfg.source_path.clone());
        let session = RobotSession { config_path, config_text };
        let t = utc_ns(SystemTime::now());
        let thread = RecordingThread::create(path, "moderator", 4096, Box::new(move |s: &mut McapSink| s.json(SESSION, "moderator.Session", t, t, &session)))?;
        let recorder = Self { handle: thread.handle().clone(), start };
        Ok((thread, recorder))
    }

    fn mono_ns(&self, t: Instant) -> u64 {
        t.saturating_duration_since(self.start).as_nanos() as u64
    }

    fn input(&self, log_ns: u64, input: RecordedInput) {
        self.handle.submit(Box::new(move |s: &mut McapSink| s.json(INPUTS, "moderator.Input", log_ns, log_ns, &input)));
    }

    pub fn message(&self, msg: &Received<'_>, via: Via, now: Instant, now_sys: SystemTime) {
        let utc = utc_ns(now_sys);
        self.input(utc, RecordedInput::Message { mono_ns: self.mono_ns(now), utc_ns: utc, via, kind: msg.message.kind(), framing: msg.framing, gn: msg.gn.clone(), security: msg.security, payload: msg.payload.to_vec() });
    }

    pub fn pose(&self, signal: &PoseSignal, now: Instant) {
        self.input(utc_ns(SystemTime::now()), RecordedInput::Pose { mono_ns: self.mono_ns(now), signal: signal.clone() });
    }

    pub fn merge(&self, signal: &MergeSignal, now: Instant) {
        self.input(utc_ns(SystemTime::now()), RecordedInput::Merge { mono_ns: self.mono_ns(now), signal: signal.clone() });
    }

    pub fn cycle(&self, c: &Cycle, now: Instant, now_sys: SystemTime) {
        let utc = utc_ns(now_sys);
        self.input(utc, RecordedInput::Cycle { mono_ns: self.mono_ns(now), utc_ns: utc, decision: decision_of(c) });
        let line = serde_json::to_value(&c.line).unwrap_or_default();
        self.handle.submit(Box::new(move |s: &mut McapSink| s.json(LOG, "moderator.LogLine", utc, utc, &line)));
    }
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
    let session = session.ok_or_else(|| anyhow!("{}: no {SESSION} message: not a moderator recording", path.display()))?;
    let cfg = match config {
        Some(c) => RobotConfig::load(c)?,
        None => RobotConfig::from_toml(&session.config_text, &session.config_path).map_err(|e| anyhow!("the config recorded in {} (from {}): {e}", path.display(), session.config_path.display()))?,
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
                let message = v2x::message::decode_message(*kind, payload).map_err(|e| anyhow!("{}: input {}: {e}", path.display(), report.inputs))?;
                let msg = Received { framing: *framing, gn: gn.clone(), payload, message, signed: None, security: *security };
                moderation.on_message_via(&msg, *via, at(*mono_ns), SystemTime::UNIX_EPOCH + Duration::from_nanos(*utc_ns));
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
