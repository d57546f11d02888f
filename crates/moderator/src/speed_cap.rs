//! The speed cap from what this site's poles and connected cars measure (issue 41): per lane
//! (direction of travel), a high percentile of the speeds seen, with the limit × factor until
//! enough have been seen; persisted across restarts. It never drops below the posted limit,
//! and below the limit × factor only once the site's own measurements say so with enough
//! samples (the log says when the cap changes and why).

use std::path::Path;

use anyhow::{anyhow, Context};
use serde::{Deserialize, Serialize};

/// Histogram bins: 0.25 m/s wide up to 80 m/s.
const BIN_MPS: f64 = 0.25;
const BINS: usize = 320;

/// What the learner has seen, per direction (index 0: along the road line, 1: against it): the
/// file it persists.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpeedCapState {
    /// Counts of speeds per 0.25 m/s bin (the last bin holds everything faster).
    pub counts: [Vec<u64>; 2],
}

impl Default for SpeedCapState {
    fn default() -> Self {
        Self { counts: [vec![0; BINS], vec![0; BINS]] }
    }
}

/// How the cap is learned.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpeedCapParams {
    pub limit_mps: f64,
    /// The cap until enough has been seen (the limit × `fusion.speed_limit_factor`).
    pub default_cap_mps: f64,
    /// The percentile of the measured speeds that becomes the cap (e.g. 99.9).
    pub percentile: f64,
    /// Speeds seen on a lane before its own percentile replaces the default.
    pub min_samples: u64,
}

/// Where a lane's cap comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CapSource {
    /// Not enough seen yet: the limit × factor.
    Default,
    /// The site's measured percentile (never below the limit).
    Measured,
}

#[derive(Debug, Clone)]
pub struct SpeedCap {
    p: SpeedCapParams,
    state: SpeedCapState,
}

impl SpeedCap {
    pub fn new(p: SpeedCapParams, state: SpeedCapState) -> Self {
        Self { p, state }
    }

    pub fn state(&self) -> &SpeedCapState {
        &self.state
    }

    fn lane(direction: f64) -> usize {
        usize::from(direction < 0.0)
    }

    /// One measured speed (m/s, its magnitude) of a road user travelling in `direction`.
    pub fn observe(&mut self, direction: f64, speed_mps: f64) {
        if !speed_mps.is_finite() || speed_mps < 0.0 {
            return;
        }
        let bin = ((speed_mps / BIN_MPS) as usize).min(BINS - 1);
        self.state.counts[Self::lane(direction)][bin] += 1;
    }

    /// Adds what another learner (another run, another day) has seen.
    pub fn merge(&mut self, other: &SpeedCapState) {
        for (mine, theirs) in self.state.counts.iter_mut().zip(&other.counts) {
            for (m, t) in mine.iter_mut().zip(theirs) {
                *m += t;
            }
        }
    }

    pub fn samples(&self, direction: f64) -> u64 {
        self.state.counts[Self::lane(direction)].iter().sum()
    }

    /// The cap of the lane travelling in `direction` (m/s) and where it comes from.
    pub fn cap(&self, direction: f64) -> (f64, CapSource) {
        let counts = &self.state.counts[Self::lane(direction)];
        let n: u64 = counts.iter().sum();
        if n < self.p.min_samples.max(1) {
            return (self.p.default_cap_mps, CapSource::Default);
        }
        let rank = ((self.p.percentile / 100.0) * n as f64).ceil().max(1.0) as u64;
        let mut seen = 0;
        let mut top = (BINS as f64) * BIN_MPS;
        for (i, c) in counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                // The bin's upper edge: the percentile is no faster than this.
                top = (i + 1) as f64 * BIN_MPS;
                break;
            }
        }
        (top.max(self.p.limit_mps), CapSource::Measured)
    }

    /// Reads a persisted state; a missing file is a fresh start.
    pub fn load(path: &Path) -> anyhow::Result<SpeedCapState> {
        let text = match std::fs::read_to_string(path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(SpeedCapState::default()),
            Err(e) => return Err(e).with_context(|| format!("speed cap state {}", path.display())),
        };
        let s: SpeedCapState = serde_json::from_str(&text)
            .map_err(|e| anyhow!("speed cap state {}: {e} (delete it to start learning afresh)", path.display()))?;
        if s.counts.iter().any(|c| c.len() != BINS) {
            return Err(anyhow!("speed cap state {}: not {BINS} bins per lane", path.display()));
        }
        Ok(s)
    }

    /// Writes the state (to a temporary file first: a crash never leaves half a file).
    pub fn save(&self, path: &Path) -> anyhow::Result<()> {
        let tmp = path.with_extension("json.tmp");
        std::fs::write(&tmp, serde_json::to_string(&self.state)?)
            .with_context(|| format!("speed cap state {}", tmp.display()))?;
        std::fs::rename(&tmp, path).with_context(|| format!("speed cap state {}", path.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: SpeedCapParams = SpeedCapParams {
        limit_mps: 50.0 / 3.6,
        default_cap_mps: 50.0 / 3.6 * 1.5,
        percentile: 99.9,
        min_samples: 1000,
    };

    #[test]
    fn the_sites_speeds_raise_and_lower_the_cap_never_below_the_limit() {
        let mut c = SpeedCap::new(P, SpeedCapState::default());
        // Until 1,000 speeds are seen: the limit × 1.5.
        for i in 0..999 {
            c.observe(1.0, 12.0 + (i % 10) as f64 * 0.5);
        }
        assert_eq!(c.cap(1.0), (P.default_cap_mps, CapSource::Default));
        // Then the measured 99.9th percentile: traffic at 12–16.5 m/s lowers it to 16.5.
        c.observe(1.0, 14.0);
        let (cap, src) = c.cap(1.0);
        assert_eq!(src, CapSource::Measured);
        assert!((16.5..=16.75).contains(&cap), "{cap}");
        // The other lane has seen nothing: still the default.
        assert_eq!(c.cap(-1.0).1, CapSource::Default);
        // Speeders at 30 m/s (2 % of the traffic) raise it above the limit × 1.5.
        for _ in 0..30 {
            c.observe(1.0, 30.0);
        }
        assert!(c.cap(1.0).0 > P.default_cap_mps && c.cap(1.0).0 <= 30.25, "{:?}", c.cap(1.0));
        // A lane whose traffic crawls at 5 m/s never gets a cap below the limit.
        for _ in 0..2000 {
            c.observe(-1.0, 5.0);
        }
        assert_eq!(c.cap(-1.0), (P.limit_mps, CapSource::Measured));
    }

    #[test]
    fn the_state_persists_and_a_bad_file_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cap.json");
        assert_eq!(SpeedCap::load(&path).unwrap(), SpeedCapState::default(), "a missing file starts afresh");
        let mut c = SpeedCap::new(P, SpeedCapState::default());
        c.observe(-1.0, 20.0);
        c.save(&path).unwrap();
        let mut again = SpeedCap::new(P, SpeedCap::load(&path).unwrap());
        assert_eq!(again.samples(-1.0), 1);
        again.merge(c.state());
        assert_eq!(again.samples(-1.0), 2);
        std::fs::write(&path, "{").unwrap();
        let e = SpeedCap::load(&path).unwrap_err().to_string();
        assert!(e.contains("cap.json"), "{e}");
    }
}
