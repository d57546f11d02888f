//! Per-stage latency samples and counters of the pipeline, kept in bounded rings so a long run
//! uses constant memory; the one ring buffer of the crate ([`Samples`]) also holds the CPM
//! scheduler's ages and encode times. The benchmark, the logs and the metrics endpoint
//! ([`crate::telemetry::health`]) read them.

use std::collections::VecDeque;

/// The pipeline stages, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    Capture,
    Roi,
    Inference,
    Decode,
    Track,
    Project,
    /// The camera's image self-diagnosis ([`crate::capture::diagnosis`]).
    Diagnosis,
}

impl Stage {
    pub const ALL: [Stage; 7] =
        [Stage::Capture, Stage::Roi, Stage::Inference, Stage::Decode, Stage::Track, Stage::Project, Stage::Diagnosis];
    pub fn name(self) -> &'static str {
        match self {
            Stage::Capture => "capture",
            Stage::Roi => "roi",
            Stage::Inference => "inference",
            Stage::Decode => "decode",
            Stage::Track => "track",
            Stage::Project => "project",
            Stage::Diagnosis => "diagnosis",
        }
    }
}

/// A bounded ring of samples with percentiles.
#[derive(Debug, Clone)]
pub struct Samples {
    ring: VecDeque<f64>,
    cap: usize,
    count: u64,
    sum: f64,
}

impl Default for Samples {
    fn default() -> Self {
        Self::new(8_192)
    }
}

impl Samples {
    pub fn new(cap: usize) -> Self {
        Self { ring: VecDeque::with_capacity(cap), cap, count: 0, sum: 0.0 }
    }

    pub fn push(&mut self, v: f64) {
        if self.ring.len() == self.cap {
            self.ring.pop_front();
        }
        self.ring.push_back(v);
        self.count += 1;
        self.sum += v;
    }

    /// How many samples are retained (at most the capacity).
    pub fn len(&self) -> usize {
        self.ring.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ring.is_empty()
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    pub fn mean(&self) -> Option<f64> {
        (self.count > 0).then(|| self.sum / self.count as f64)
    }

    /// The retained samples, oldest first.
    pub fn values(&self) -> impl Iterator<Item = f64> + '_ {
        self.ring.iter().copied()
    }

    /// Nearest-rank percentile of the retained samples (p in 0..=100).
    pub fn percentile(&self, p: f64) -> Option<f64> {
        percentile(self.ring.iter().copied(), p)
    }
}

/// Nearest-rank percentile of any sample set.
pub fn percentile(values: impl Iterator<Item = f64>, p: f64) -> Option<f64> {
    let mut v: Vec<f64> = values.filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let rank = ((p / 100.0) * v.len() as f64).ceil().max(1.0) as usize;
    Some(v[rank.min(v.len()) - 1])
}

/// Stage latencies of one camera path.
#[derive(Debug, Clone, Default)]
pub struct StageTimes {
    pub stages: [Samples; 7],
    pub frames: u64,
    /// When the first frame's processing started and the last one's ended: the span over
    /// which the path's frame rate is measured (model loading excluded).
    pub first_start: Option<std::time::Instant>,
    pub last_end: Option<std::time::Instant>,
}

impl StageTimes {
    /// Processed frames per second over the processing span.
    pub fn fps(&self) -> Option<f64> {
        let (a, b) = (self.first_start?, self.last_end?);
        let span = b.saturating_duration_since(a).as_secs_f64();
        (self.frames > 1 && span > 0.0).then(|| self.frames as f64 / span)
    }

    pub fn record(&mut self, stage: Stage, ms: f64) {
        self.stages[stage as usize].push(ms);
    }
    pub fn get(&self, stage: Stage) -> &Samples {
        &self.stages[stage as usize]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_nearest_rank() {
        let mut s = Samples::new(100);
        for i in 1..=100 {
            s.push(i as f64);
        }
        assert_eq!(s.percentile(50.0), Some(50.0));
        assert_eq!(s.percentile(99.0), Some(99.0));
        assert_eq!(s.percentile(100.0), Some(100.0));
        s.push(1000.0); // ring drops 1
        assert_eq!(s.percentile(0.0), Some(2.0));
        assert_eq!(Samples::new(4).percentile(50.0), None);
    }
}
