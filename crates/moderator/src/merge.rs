//! Whether a local road user is trying to merge: live [`v2x::merge::MergeSignal`] datagrams
//! (held for `hold` after the last `true`), or a replay file for experiments.

use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context};
use v2x::merge::{Manoeuvre, MergeSignal};

/// The merge signal: true while a `true` arrived within `hold`, or while the replay says so.
#[derive(Debug, Clone)]
pub struct MergeState {
    last_true: Option<Instant>,
    /// The manoeuvre the last `true` stated (None = not stated: the most demanding).
    manoeuvre: Option<Manoeuvre>,
    hold: Duration,
    replay: Vec<(f64, bool)>,
    replay_next: usize,
    replay_value: bool,
}

impl MergeState {
    pub fn new(hold: Duration, replay: Vec<(f64, bool)>) -> Self {
        Self { last_true: None, manoeuvre: None, hold, replay, replay_next: 0, replay_value: false }
    }

    /// A received signal: `true` (re)starts the hold, `false` ends it at once.
    pub fn on_signal(&mut self, signal: &MergeSignal, now: Instant) {
        self.last_true = signal.merge.then_some(now);
        if signal.merge {
            self.manoeuvre = signal.manoeuvre;
        }
    }

    /// The manoeuvre of the merge signalled (None = unknown; a replay states none).
    pub fn manoeuvre(&self) -> Option<Manoeuvre> {
        if self.replay_value {
            return None;
        }
        self.manoeuvre
    }

    /// Whether a merge is signalled at `now`, `since_start_s` into the run (for the replay).
    pub fn active(&mut self, now: Instant, since_start_s: f64) -> bool {
        while self.replay_next < self.replay.len() && self.replay[self.replay_next].0 <= since_start_s {
            self.replay_value = self.replay[self.replay_next].1;
            self.replay_next += 1;
        }
        self.replay_value || self.last_true.is_some_and(|t| now.saturating_duration_since(t) <= self.hold)
    }
}

/// Reads a merge replay file: JSON lines `{"t_s": …, "merge": …}`; errors name the line.
pub fn read_merge_replay(path: &Path) -> anyhow::Result<Vec<(f64, bool)>> {
    #[derive(serde::Deserialize)]
    struct Entry {
        t_s: f64,
        merge: bool,
    }
    let text = std::fs::read_to_string(path).with_context(|| format!("merge replay {}", path.display()))?;
    let mut v = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let e: Entry = serde_json::from_str(line).map_err(|e| {
            anyhow!(
                "merge replay {}:{}: {e} (each line is {{\"t_s\": seconds, \"merge\": true|false}})",
                path.display(),
                i + 1
            )
        })?;
        v.push((e.t_s, e.merge));
    }
    v.sort_by(|a, b| a.0.total_cmp(&b.0));
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn merge_replay_errors_name_the_line() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.jsonl");
        std::fs::write(&p, "{\"t_s\": 1.0, \"merge\": true}\n{\"t_s\": \"x\", \"merge\": false}\n").unwrap();
        let e = read_merge_replay(&p).unwrap_err().to_string();
        assert!(e.contains("m.jsonl:2") && e.contains("t_s"), "{e}");
        std::fs::write(&p, "{\"t_s\": 2.0, \"merge\": false}\n{\"t_s\": 1.0, \"merge\": true}\n").unwrap();
        let r = read_merge_replay(&p).unwrap();
        assert_eq!(r, vec![(1.0, true), (2.0, false)]);
        let mut m = MergeState::new(Duration::from_millis(500), r);
        let now = Instant::now();
        assert!(!m.active(now, 0.5));
        assert!(m.active(now, 1.5));
        assert!(!m.active(now, 2.5));
        m.on_signal(&MergeSignal::bare(true), now);
        assert!(m.active(now + Duration::from_millis(400), 3.0));
        assert!(!m.active(now + Duration::from_millis(600), 3.0));
        m.on_signal(&MergeSignal::bare(true), now);
        m.on_signal(&MergeSignal::bare(false), now);
        assert!(!m.active(now, 3.0), "false ends the hold at once");
    }
}
