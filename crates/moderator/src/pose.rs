//! Where the robot really is: a pose feed (`[pose] listen`, UDP/JSON datagrams from the
//! robot's localisation), for its own CAMs (position, speed, heading, path history) and for the
//! GeoBroadcast and DENM relevance checks. Without a fresh pose the configured standby point is
//! the documented fallback, with the reason in the log and in health. (The Zone of Danger stays
//! where the map puts it: it is the merge area at the gate, not the robot.)
//!
//! A datagram is `{"lat": 52.26701, "lon": 10.52101, "heading_deg": 90.0, "speed_mps": 0.4}` or,
//! in the map's local plane about the standby point, `{"east_m": 1.5, "north_m": 3.0, ...}`;
//! `heading_deg` (clockwise from North), `speed_mps` and their 95 % confidences
//! `heading_confidence_deg`, `speed_confidence_mps` are optional: what the feed does not state
//! the CAM sends as unavailable, never a guess.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use serde::Deserialize;
use v2x::cam::PathPoint;
use v2x::geo::LocalFrame;

/// One pose datagram.
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct PoseSignal {
    pub lat: Option<f64>,
    pub lon: Option<f64>,
    pub east_m: Option<f64>,
    pub north_m: Option<f64>,
    pub heading_deg: Option<f64>,
    pub speed_mps: Option<f64>,
    pub heading_confidence_deg: Option<f64>,
    pub speed_confidence_mps: Option<f64>,
}

impl PoseSignal {
    /// Parses a datagram; the error says what is wrong with it.
    pub fn parse(datagram: &[u8]) -> Result<Self, String> {
        let p: Self = serde_json::from_slice(datagram).map_err(|e| format!("pose: {e}"))?;
        p.validate()
    }

    /// Checks a pose from any source (the UDP datagram, a ROS message).
    pub fn validate(self) -> Result<Self, String> {
        let p = self;
        let finite = |v: Option<f64>| v.is_none_or(f64::is_finite);
        if !(finite(p.lat)
            && finite(p.lon)
            && finite(p.east_m)
            && finite(p.north_m)
            && finite(p.heading_deg)
            && finite(p.speed_mps)
            && finite(p.heading_confidence_deg)
            && finite(p.speed_confidence_mps))
        {
            return Err("pose: a value is not a finite number".into());
        }
        if p.heading_confidence_deg.is_some_and(|c| c <= 0.0) || p.speed_confidence_mps.is_some_and(|c| c <= 0.0) {
            return Err("pose: heading_confidence_deg and speed_confidence_mps must be positive".into());
        }
        match (p.lat, p.lon, p.east_m, p.north_m) {
            (Some(la), Some(lo), None, None) if la.abs() <= 90.0 && lo.abs() <= 180.0 => Ok(p),
            (None, None, Some(_), Some(_)) => Ok(p),
            _ => Err("pose: give either `lat` and `lon` (WGS84 degrees) or `east_m` and `north_m` (map plane)".into()),
        }
    }
}

/// The robot's pose as used this cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub east_m: f64,
    pub north_m: f64,
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub heading_deg: Option<f64>,
    pub heading_confidence_deg: Option<f64>,
    pub speed_mps: Option<f64>,
    pub speed_confidence_mps: Option<f64>,
}

/// Live poses, their path, and the fallback.
pub struct PoseState {
    frame: LocalFrame,
    stale_after: Duration,
    /// Whether a pose feed is configured (without one the standby point is no fault).
    configured: bool,
    last: Option<(Instant, Pose)>,
    /// Path history points (time, lat, lon), newest last.
    path: VecDeque<(Instant, f64, f64)>,
}

/// Path history: a point whenever the robot moved this far, at most this many, this old.
const PATH_STEP_M: f64 = 1.0;
const PATH_POINTS: usize = 40;
const PATH_MAX_AGE: Duration = Duration::from_secs(30);

impl PoseState {
    pub fn new(frame: LocalFrame, stale_after: Duration, configured: bool) -> Self {
        Self { frame, stale_after, configured, last: None, path: VecDeque::with_capacity(PATH_POINTS + 1) }
    }

    /// A pose datagram that arrived at `now`.
    pub fn on_signal(&mut self, s: &PoseSignal, now: Instant) {
        let ((e, n), (lat, lon)) = match (s.lat, s.lon, s.east_m, s.north_m) {
            (Some(la), Some(lo), _, _) => (self.frame.to_local(la, lo), (la, lo)),
            (_, _, Some(e), Some(n)) => ((e, n), self.frame.to_wgs84(e, n)),
            _ => return,
        };
        self.last = Some((
            now,
            Pose {
                east_m: e,
                north_m: n,
                lat_deg: lat,
                lon_deg: lon,
                heading_deg: s.heading_deg,
                heading_confidence_deg: s.heading_confidence_deg,
                speed_mps: s.speed_mps.map(f64::abs),
                speed_confidence_mps: s.speed_confidence_mps,
            },
        ));
        let moved =
            self.path.back().is_none_or(|&(_, la, lo)| v2x::geo::geodesic_distance_m(la, lo, lat, lon) >= PATH_STEP_M);
        if moved {
            self.path.push_back((now, lat, lon));
            if self.path.len() > PATH_POINTS {
                self.path.pop_front();
            }
        }
    }

    /// The pose to use at `now`, and why the fallback is used when it is. The fallback is the
    /// standby point with no heading and no speed: nothing measured them.
    pub fn current(&self, now: Instant) -> (Pose, Option<String>) {
        match self.last {
            Some((t, p)) if now.saturating_duration_since(t) <= self.stale_after => (p, None),
            last => {
                let (lat, lon) = (self.frame.lat0_deg, self.frame.lon0_deg);
                let standby = Pose {
                    east_m: 0.0,
                    north_m: 0.0,
                    lat_deg: lat,
                    lon_deg: lon,
                    heading_deg: None,
                    heading_confidence_deg: None,
                    speed_mps: None,
                    speed_confidence_mps: None,
                };
                let why = match last {
                    _ if !self.configured => None,
                    None => Some("no pose received yet: CAMs carry the standby point".to_string()),
                    Some((t, _)) => Some(format!(
                        "pose {:.1} s old (limit {:.1} s): CAMs carry the standby point",
                        now.saturating_duration_since(t).as_secs_f64(),
                        self.stale_after.as_secs_f64()
                    )),
                };
                (standby, why)
            }
        }
    }

    /// The path history for a CAM at `now` (newest first, the current position left out).
    pub fn path_history(&mut self, now: Instant, out: &mut Vec<PathPoint>) {
        out.clear();
        while self.path.front().is_some_and(|&(t, _, _)| now.saturating_duration_since(t) > PATH_MAX_AGE) {
            self.path.pop_front();
        }
        let live = self.last.is_some_and(|(t, _)| now.saturating_duration_since(t) <= self.stale_after);
        if !live {
            return;
        }
        out.extend(self.path.iter().rev().skip(1).map(|&(t, lat, lon)| PathPoint {
            lat_deg: lat,
            lon_deg: lon,
            age_s: Some(now.saturating_duration_since(t).as_secs_f64()),
        }));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn live_pose_path_and_fallback() {
        let frame = LocalFrame::new(52.267, 10.521);
        let mut p = PoseState::new(frame, Duration::from_secs(1), true);
        let t0 = Instant::now();
        let (pose, why) = p.current(t0);
        assert_eq!((pose.east_m, pose.north_m), (0.0, 0.0));
        assert!(why.unwrap().contains("no pose received yet"));
        for i in 0..5 {
            p.on_signal(
                &PoseSignal::parse(
                    format!(
                        r#"{{"east_m": {}, "north_m": 2.0, "speed_mps": 1.5, "heading_deg": 0.0}}"#,
                        i as f64 * 2.0
                    )
                    .as_bytes(),
                )
                .unwrap(),
                t0 + Duration::from_millis(200 * i),
            );
        }
        let now = t0 + Duration::from_millis(900);
        let (pose, why) = p.current(now);
        assert!(why.is_none() && (pose.east_m - 8.0).abs() < 1e-9 && pose.speed_mps == Some(1.5));
        assert_eq!(pose.speed_confidence_mps, None, "the feed stated no confidence");
        let mut path = Vec::new();
        p.path_history(now, &mut path);
        assert_eq!(path.len(), 4, "earlier points, newest first");
        assert!(path[0].age_s.unwrap() < path[3].age_s.unwrap());
        // Stale: the standby point, with the reason.
        let (pose, why) = p.current(now + Duration::from_secs(2));
        assert_eq!(
            (pose.east_m, pose.heading_deg, pose.speed_mps),
            (0.0, None, None),
            "the standby point: nothing measured a heading or a speed"
        );
        assert!(why.unwrap().contains("old"));
        // Without a configured feed the standby point is no fault.
        assert_eq!(PoseState::new(frame, Duration::from_secs(1), false).current(t0).1, None);
    }

    #[test]
    fn bad_pose_datagrams_are_named() {
        assert!(PoseSignal::parse(br#"{"lat": 52.0}"#).unwrap_err().contains("either"));
        assert!(PoseSignal::parse(br#"{"lat": 95.0, "lon": 1.0}"#).is_err());
        assert!(PoseSignal::parse(br#"{"east_m": 1.0, "north_m": 1.0, "yaw": 3}"#).unwrap_err().contains("yaw"));
        assert!(PoseSignal::parse(b"nonsense").is_err());
        assert!(PoseSignal::parse(br#"{"lat": 52.0, "lon": 10.0, "speed_mps": 1.0}"#).is_ok());
    }
}
