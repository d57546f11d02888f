//! When the robot sends its own CAM: EN 302 637-2 V1.4.1 clause 6.1.3 generation rules.
//! T_GenCamMin = 100 ms, T_GenCamMax = 1000 ms. Condition 1: a CAM is due when, since the last
//! CAM, the heading changed by more than 4°, the position by more than 4 m, or the speed by
//! more than 0.5 m/s; T_GenCam then becomes the time since the last CAM. Condition 2: a CAM is
//! due when T_GenCam has passed; after N_GenCam = 3 such CAMs in a row T_GenCam goes back to
//! T_GenCamMax. A standing robot therefore sends one CAM per second. The low-frequency
//! container is due in the first CAM and then whenever 500 ms have passed since the last one.

use std::time::{Duration, Instant};

pub const T_GEN_CAM_MIN: Duration = Duration::from_millis(100);
pub const T_GEN_CAM_MAX: Duration = Duration::from_millis(1000);
/// CAMs that keep a dynamically triggered interval.
pub const N_GEN_CAM: u32 = 3;
/// Least time between two low-frequency containers.
pub const T_GEN_CAM_LF: Duration = Duration::from_millis(500);

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kinematics {
    pub east_m: f64,
    pub north_m: f64,
    pub heading_deg: f64,
    pub speed_mps: f64,
}

#[derive(Debug)]
pub struct CamTrigger {
    last: Option<(Instant, Kinematics)>,
    t_gen_cam: Duration,
    /// Condition-2 CAMs left at the triggered interval.
    n_left: u32,
    last_low_frequency: Option<Instant>,
}

impl Default for CamTrigger {
    fn default() -> Self {
        Self { last: None, t_gen_cam: T_GEN_CAM_MAX, n_left: 0, last_low_frequency: None }
    }
}

/// Smallest angle between two headings, degrees.
fn heading_diff(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(360.0);
    d.min(360.0 - d)
}

impl CamTrigger {
    /// Whether a CAM is due now; records it as sent when it is.
    pub fn due(&mut self, now: Instant, k: Kinematics) -> bool {
        let due = match self.last {
            None => true,
            Some((t, last)) => {
                let dt = now.saturating_duration_since(t);
                let moved = ((k.east_m - last.east_m).powi(2) + (k.north_m - last.north_m).powi(2)).sqrt();
                let dynamic = heading_diff(k.heading_deg, last.heading_deg) > 4.0
                    || moved > 4.0
                    || (k.speed_mps - last.speed_mps).abs() > 0.5;
                if dt < T_GEN_CAM_MIN {
                    false
                } else if dynamic {
                    self.t_gen_cam = dt.min(T_GEN_CAM_MAX);
                    self.n_left = N_GEN_CAM;
                    true
                } else if dt >= self.t_gen_cam {
                    if self.n_left > 0 {
                        self.n_left -= 1;
                        if self.n_left == 0 {
                            self.t_gen_cam = T_GEN_CAM_MAX;
                        }
                    }
                    true
                } else {
                    false
                }
            }
        };
        if due {
            self.last = Some((now, k));
        }
        due
    }

    /// For a CAM generated now: whether it carries the low-frequency container (recorded).
    pub fn low_frequency_due(&mut self, now: Instant) -> bool {
        let due = self.last_low_frequency.is_none_or(|t| now.saturating_duration_since(t) >= T_GEN_CAM_LF);
        if due {
            self.last_low_frequency = Some(now);
        }
        due
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn k(e: f64, h: f64, v: f64) -> Kinematics {
        Kinematics { east_m: e, north_m: 0.0, heading_deg: h, speed_mps: v }
    }

    #[test]
    fn standing_sends_every_second() {
        let mut c = CamTrigger::default();
        let t0 = Instant::now();
        assert!(c.due(t0, k(0.0, 0.0, 0.0)));
        assert!(!c.due(t0 + Duration::from_millis(500), k(0.0, 0.0, 0.0)));
        assert!(!c.due(t0 + Duration::from_millis(999), k(0.0, 0.0, 0.0)));
        assert!(c.due(t0 + Duration::from_millis(1000), k(0.0, 0.0, 0.0)));
    }

    #[test]
    fn dynamic_triggers_and_minimum_gap() {
        let t0 = Instant::now();
        for (after, moved) in
            [(k(0.0, 4.5, 0.0), "heading"), (k(4.1, 0.0, 0.0), "position"), (k(0.0, 0.0, 0.6), "speed")]
        {
            let mut c = CamTrigger::default();
            c.due(t0, k(0.0, 0.0, 0.0));
            assert!(!c.due(t0 + Duration::from_millis(50), after), "{moved}: faster than T_GenCamMin");
            assert!(c.due(t0 + Duration::from_millis(150), after), "{moved} trigger");
        }
        let mut c = CamTrigger::default();
        c.due(t0, k(0.0, 359.0, 0.0));
        assert!(!c.due(t0 + Duration::from_millis(200), k(0.0, 2.0, 0.0)), "3° across north is no trigger");
        assert!(!c.due(t0 + Duration::from_millis(300), k(3.9, 359.0, 0.4)), "below every threshold");
    }

    #[test]
    fn a_triggered_interval_holds_for_n_gen_cam_cams() {
        let mut c = CamTrigger::default();
        let t0 = Instant::now();
        let ms = |m: u64| t0 + Duration::from_millis(m);
        assert!(c.due(t0, k(0.0, 0.0, 0.0)));
        // Moving 5 m in 400 ms: condition 1, T_GenCam = 400 ms.
        assert!(c.due(ms(400), k(5.0, 0.0, 0.0)));
        // Standing from then on: the next 3 CAMs come every 400 ms (condition 2)...
        for (i, at) in [800u64, 1200, 1600].into_iter().enumerate() {
            assert!(!c.due(ms(at - 10), k(5.0, 0.0, 0.0)), "CAM {i} early");
            assert!(c.due(ms(at), k(5.0, 0.0, 0.0)), "CAM {i} at {at} ms");
        }
        // ...then T_GenCam is back at 1 s.
        assert!(!c.due(ms(2400), k(5.0, 0.0, 0.0)));
        assert!(c.due(ms(2600), k(5.0, 0.0, 0.0)));
    }

    #[test]
    fn low_frequency_container_first_then_every_500_ms() {
        let mut c = CamTrigger::default();
        let t0 = Instant::now();
        assert!(c.low_frequency_due(t0), "the first CAM");
        assert!(!c.low_frequency_due(t0 + Duration::from_millis(300)));
        assert!(c.low_frequency_due(t0 + Duration::from_millis(500)));
    }
}
