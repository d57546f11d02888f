//! The freshest state of every live track from both cameras. Camera workers write into it;
//! the CPM scheduler reads a snapshot on its own clock. Entries older than a limit are purged,
//! so the table cannot grow without bound.

use std::collections::HashMap;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use crate::types::{CaptureTime, RoadObject, SeenSpan};
use v2x::sync::Locked;

#[derive(Default)]
pub struct ObjectTable {
    inner: Mutex<Inner>,
    /// Woken whenever a frame's objects land (the CPM scheduler's frame-aligned trigger).
    landed: tokio::sync::Notify,
}

#[derive(Default)]
struct Inner {
    objects: HashMap<u16, RoadObject>,
    /// Capture time of the newest frame that wrote to the table.
    newest_capture: Option<CaptureTime>,
    /// When the last frame landed (monotonic).
    last_landing: Option<Instant>,
    /// Frames landed so far: each landing's number (1, 2, …) orders the two cameras' writes.
    landings: u64,
    /// Per sensor: its newest frame's capture and what of its view that frame could see
    /// ([`crate::capture::diagnosis`]). What a CPM claims to perceive comes from here.
    sensors: Vec<SensorState>,
}

#[derive(Debug, Clone, Copy)]
struct SensorState {
    sensor_id: u8,
    newest: Instant,
    seen: Option<SeenSpan>,
}

impl ObjectTable {
    pub fn new() -> Self {
        Self::default()
    }

    /// Records this frame's objects of the camera with `sensor_id` and remembers the frame's
    /// capture time and what of its view the camera could see in it (`seen`: `None` =
    /// nothing). Returns the landing's number.
    pub fn update_frame(
        &self,
        sensor_id: u8,
        seen: Option<SeenSpan>,
        captured: CaptureTime,
        objects: &[RoadObject],
    ) -> u64 {
        let mut g = self.inner.locked();
        let state = SensorState { sensor_id, newest: captured.mono, seen };
        match g.sensors.iter_mut().find(|s| s.sensor_id == sensor_id) {
            Some(s) => *s = state,
            None => g.sensors.push(state),
        }
        for o in objects {
            match g.objects.get_mut(&o.track_id) {
                Some(slot) => slot.clone_from(o),
                None => {
                    g.objects.insert(o.track_id, o.clone());
                }
            }
        }
        if g.newest_capture.is_none_or(|n| captured.mono > n.mono) {
            g.newest_capture = Some(captured);
        }
        g.last_landing = Some(Instant::now());
        g.landings += 1;
        let landing = g.landings;
        drop(g);
        self.landed.notify_waiters();
        landing
    }

    /// When the latest frame's objects landed.
    pub fn last_landing(&self) -> Option<Instant> {
        self.inner.locked().last_landing
    }

    /// Wakes on the next landing (see [`tokio::sync::Notify::notified`]).
    pub fn landed(&self) -> &tokio::sync::Notify {
        &self.landed
    }

    /// Copies objects observed within `max_age` of `now` into `out` (cleared first), ordered
    /// by track id, and drops entries older than `purge_after`.
    pub fn snapshot(
        &self,
        now: Instant,
        max_age: Duration,
        purge_after: Duration,
        out: &mut Vec<RoadObject>,
    ) -> Option<CaptureTime> {
        self.snapshot_counted(now, max_age, purge_after, out).0
    }

    /// [`Self::snapshot`], and the number of the last landing it holds.
    pub fn snapshot_counted(
        &self,
        now: Instant,
        max_age: Duration,
        purge_after: Duration,
        out: &mut Vec<RoadObject>,
    ) -> (Option<CaptureTime>, u64) {
        out.clear();
        let mut g = self.inner.locked();
        g.objects.retain(|_, o| o.captured.age(now) <= purge_after);
        out.extend(g.objects.values().filter(|o| o.captured.age(now) <= max_age).cloned());
        out.sort_by_key(|o| o.track_id);
        (g.newest_capture, g.landings)
    }

    /// The sensors that perceive at `now` into `out` (cleared first, by id), with what of
    /// their view they see: their newest frame is at most `max_age` old and could see. A
    /// camera that stalled, ended or cannot see (frozen, covered, blinded) is not among them,
    /// and its region is not claimed.
    pub fn perceiving(&self, now: Instant, max_age: Duration, out: &mut Vec<(u8, SeenSpan)>) {
        out.clear();
        let g = self.inner.locked();
        out.extend(
            g.sensors
                .iter()
                .filter(|s| now.saturating_duration_since(s.newest) <= max_age)
                .filter_map(|s| Some((s.sensor_id, s.seen?))),
        );
        out.sort_unstable_by_key(|&(id, _)| id);
    }

    pub fn len(&self) -> usize {
        self.inner.locked().objects.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Capture time of the newest frame written, for staleness checks.
    pub fn newest_capture(&self) -> Option<CaptureTime> {
        self.inner.locked().newest_capture
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::types::CameraId;

    pub(crate) fn object(id: u16, captured: CaptureTime) -> RoadObject {
        RoadObject::on_ray(CameraId { name: "left".into(), sensor_id: 1 }, id, 20.0, Some(-10.0), 90.0, captured)
    }

    #[test]
    fn keeps_freshest_and_filters_old() {
        let t = ObjectTable::new();
        let old = CaptureTime {
            mono: Instant::now() - Duration::from_millis(900),
            utc: std::time::SystemTime::now(),
            stream_us: 0,
        };
        let new = CaptureTime::now();
        t.update_frame(1, Some(SeenSpan::FULL), old, &[object(1, old), object(2, old)]);
        t.update_frame(1, Some(SeenSpan::FULL), new, &[object(2, new)]);
        let mut out = Vec::new();
        let newest = t.snapshot(Instant::now(), Duration::from_millis(500), Duration::from_secs(5), &mut out);
        assert_eq!(out.iter().map(|o| o.track_id).collect::<Vec<_>>(), vec![2]);
        assert_eq!(newest.unwrap().mono, new.mono);
        t.snapshot(Instant::now(), Duration::from_millis(500), Duration::from_millis(100), &mut out);
        assert_eq!(t.len(), 1, "the 900 ms old entry is purged");
    }
}
