//! `moderator campaign`: a Monte-Carlo safety campaign. N randomized scenarios of the merge run
//! in virtual time through the real decision cycle ([`crate::harness`]; every CAM and CPM
//! through the real encoder and decoder) and are scored against the simulated ground truth.
//!
//! The world of one scenario: a straight main road 8 m north of the robot, a 50 m Zone of
//! Danger centred on the robot's projection, the pole 20 m west of the robot with a camera each
//! way, 1–6 road users (cars, trucks, motorcycles, cyclists) from either side at 2–30 m/s —
//! cruising, braking to a stop inside the zone, or accelerating — connected (CAMs at 1–10 Hz)
//! or not, message loss, CPM latency, camera misses, a perception error model, the pole going
//! silent, and merge requests at random times.
//!
//! The perception error model is the pole's measured one (bench/RESULTS.md, accuracy bench):
//! Gaussian errors with the measured p95 of distance and speed, heavy tails (a 3× wider
//! Gaussian at a configurable rate), occlusion episodes and id switches; the pole *states* its
//! own (wider) confidences, as the real one does. Positions and speeds are the object's
//! reference point; road users are points along the road.
//!
//! Metrics (per merge request, after the robot's first decision cycle on it):
//! - **unsafe PASS**: the robot is not showing STOP while a true road user is inside the zone
//!   or enters it within `tau_cross_s`;
//! - **warning margin**: for each true entry during a merge request, entry time − start of the
//!   STOP that covers it;
//! - **false STOP share**: STOP time during which no true road user is inside or enters within
//!   τ_th + `false_stop_margin_s`, over all STOP time;
//! - **availability**: the truly safe merge-request time shown as PASS, over all of it.
//!
//! A scenario is *beyond its stated confidence and the stale limit* when one of these holds
//! (each named in its result): a heavy-tail value; CPM latency beyond
//! `decision.stale_after_s`; the pole going silent; a road user whose freshest measurement at
//! the robot grew older than `fusion.permanence_s` while it was within reach of the zone; a
//! road user hidden from the pole before it had been perceived (before any report of it had
//! reached the robot); or one nothing could perceive
//! `tau_cross_s` + the CPM latency before it entered the zone (outside the camera range and not
//! connected). Otherwise it is an *occlusion* scenario when a road user the pole had perceived
//! was hidden for a while, else *within*; the three are reported apart.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};

use crate::pole::{pole_cpm, SeenObject};
use anyhow::{anyhow, Context};
use serde::{Deserialize, Serialize};
use v2x::cam::{self, Cam};
use v2x::cpm::{self, CpmEncoding};
use v2x::framing::{Framing, GnSource, MessageKind};
use v2x::geo::LocalFrame;
use v2x::{GeoPosition, TimestampIts};

use crate::harness::VirtualRobot;
pub use crate::rng::Rng;
pub use crate::world::{Kind, Motion, RoadUser};
use moderator::config::RobotConfig;
use moderator::decision::{Request, State};
use moderator::manoeuvre::{ConflictArea, Manoeuvre};
use moderator::zone::{ThreatClass, ThreatModel, ZoneOfDanger, STOPPED_MPS};

/// The robot's standby position for every scenario (any site would do).
const ORIGIN: (f64, f64) = (52.2670, 10.5210);
/// The main road runs east–west this far north of the robot.
const ROAD_NORTH_M: f64 = 8.0;
/// Users beyond this distance from the robot have left the scene.
const SCENE_HALF_LENGTH_M: f64 = 400.0;
/// Simulation step.
const STEP_S: f64 = 0.01;
/// CAMs reach the robot this long after generation.
const CAM_LATENCY_S: f64 = 0.02;

mod config;
mod report;
mod run;
mod scenario;

/// A road user's state while it is in the scene (within [`SCENE_HALF_LENGTH_M`] of the robot).
fn in_scene(u: &RoadUser, t: f64) -> Option<(f64, f64)> {
    u.state(t).filter(|(x, _)| x.abs() <= SCENE_HALF_LENGTH_M)
}

pub use config::*;
pub use report::*;
pub use run::*;
pub use scenario::*;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scenarios_repeat_and_results_score() {
        let cfg = CampaignConfig::default();
        assert_eq!(Scenario::sample(&cfg, 1, 42), Scenario::sample(&cfg, 1, 42));
        assert_ne!(Scenario::sample(&cfg, 1, 42), Scenario::sample(&cfg, 1, 43));
        let all = run_all(&cfg, 40, 1, 2).unwrap();
        assert_eq!(all.len(), 40);
        let r = report(&all, 1, 1.0, None).unwrap();
        assert_eq!(r.by_condition.iter().filter(|c| c.condition == "cpm_loss").map(|c| c.scenarios).sum::<usize>(), 40);
        assert!(r.availability.is_some() && r.false_stop_share.is_some());
    }

    #[test]
    fn a_blind_robot_is_caught_passing() {
        // The scorer must be able to fail: a robot whose pole sees nothing (every object
        // missed, the CPMs still coming) and that takes what no pole perceives for a free road
        // lets a connected-less car through while a merge is requested.
        let mut cfg = CampaignConfig::default();
        cfg.pole.outlier_rate = 0.0;
        cfg.moderator.decision = Some(toml::from_str("stale_after_s = 100.0").unwrap());
        cfg.moderator.fusion = Some(toml::from_str("open_ends = false").unwrap());
        let s = Scenario {
            index: 0,
            seed: 0,
            users: vec![RoadUser {
                id: 1,
                kind: Kind::Car,
                direction: 1.0,
                x0_m: -120.0,
                appears_s: 0.0,
                speed_mps: 15.0,
                motion: Motion::Cruise,
                cam_hz: None,
                cam_phase_s: 0.0,
            }],
            merges: vec![[1.0, 12.0]],
            manoeuvres: vec![MergeKind { manoeuvre: Manoeuvre::LeftTurn, stated: true }],
            penetration: 0.0,
            cam_loss: 0.0,
            cpm_loss: 0.0,
            cpm_latency_s: 0.1,
            camera_miss: 1.0,
            pole_silent_at_s: None,
            noise_seed: 3,
            occlusions: vec![],
            id_switches: vec![],
        };
        let robot = cfg.robot_config().unwrap();
        let r = run_scenario(&s, &cfg, &robot, None).unwrap();
        assert!(r.unsafe_pass_s > 1.0, "{r:?}");
        // The real robot with a pole that sees: the same scenario is safe.
        let s = Scenario { camera_miss: 0.0, ..s };
        let cfg = CampaignConfig { moderator: Default::default(), ..cfg };
        let r = run_scenario(&s, &cfg, &cfg.robot_config().unwrap(), None).unwrap();
        assert_eq!(r.unsafe_pass_s, 0.0, "{r:?}");
        assert!(r.beyond.is_empty(), "{:?}", r.beyond);
        assert_eq!(r.warning_margins_s.len(), 1);
    }

    #[test]
    fn a_request_behind_another_counts_from_when_it_reaches_the_head() {
        // Scenario 6288 of seed 1: a right turn PASSed (the car comes in the far lane), and a
        // left turn that waited behind it. The robot is asked about one road user at a time:
        // the left turn is news to it when the right turn has gone, and is judged from then.
        let cfg = CampaignConfig::default();
        let s = Scenario {
            index: 0,
            seed: 0,
            users: vec![RoadUser {
                id: 1,
                kind: Kind::Car,
                direction: -1.0,
                x0_m: 400.0,
                appears_s: -25.0,
                speed_mps: 10.0,
                motion: Motion::Cruise,
                cam_hz: None,
                cam_phase_s: 0.0,
            }],
            merges: vec![[1.0, 8.03], [3.0, 12.0]],
            manoeuvres: vec![
                MergeKind { manoeuvre: Manoeuvre::RightTurn, stated: true },
                MergeKind { manoeuvre: Manoeuvre::LeftTurn, stated: true },
            ],
            penetration: 0.0,
            cam_loss: 0.0,
            cpm_loss: 0.0,
            cpm_latency_s: 0.1,
            camera_miss: 0.0,
            pole_silent_at_s: None,
            noise_seed: 3,
            occlusions: vec![],
            id_switches: vec![],
        };
        assert_eq!(s.request_at(2.0).map(|(i, start, _)| (i, start)), Some((0, 1.0)));
        assert_eq!(s.request_at(9.0).map(|(i, start, _)| (i, start)), Some((1, 8.03)));
        let robot = cfg.robot_config().unwrap();
        let mut log = Vec::new();
        let r = run_scenario(&s, &cfg, &robot, Some(&mut log)).unwrap();
        assert_eq!(r.unsafe_pass_s, 0.0, "{r:?}");
        // The right turn was let through (the car is in the far lane), the left turn was not.
        let state_at = |t: f64| log.iter().find(|l| (l.t_s - t).abs() < 0.05).map(|l| l.state);
        assert_eq!(state_at(5.0), Some(moderator::decision::State::Safe), "{r:?}");
        assert_eq!(state_at(8.3), Some(moderator::decision::State::Danger), "{r:?}");
    }
}
