//! When the robot sends its own CAM: EN 302 637-2 V1.4.1 clause 6.1.3 generation rules.
//! T_GenCamMin = 100 ms, T_GenCamMax = 1000 ms; between them a CAM is due when, since the
//! last CAM, the heading changed by more than 4°, the position by more than 4 m, or the speed
//! by more than 0.5 m/s. A standing robot therefore sends one CAM per second.

use std::time::{Duration, Instant};

pub const T_GEN_CAM_MIN: Duration = Duration::from_millis(100);
pub const T_GEN_CAM_MAX: Duration = Duration::from_millis(1000);

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kinematics {
    pub east_m: f64,
    pub north_m: f64,
    pub heading_deg: f64,
    pub speed_mps: f64,
}

#[derive(Debug, Default)]
pub struct CamTrigger {
    last: Option<(Instant, Kinematics)>,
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
                if dt < T_GEN_CAM_MIN {
                    false
                } else if dt >= T_GEN_CAM_MAX {
                    true
                } else {
                    let moved = ((k.east_m - last.east_m).powi(2) + (k.north_m - last.north_m).powi(2)).sqrt();
                    heading_diff(k.heading_deg, last.heading_deg) > 4.0 || moved > 4.0 || (k.speed_mps - last.speed_mps).abs() > 0.5
                }
            }
        };
        if due {
            self.last = Some((now, k));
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
        for (after, moved) in [(k(0.0, 4.5, 0.0), "heading"), (k(4.1, 0.0, 0.0), "position"), (k(0.0, 0.0, 0.6), "speed")] {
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
}
