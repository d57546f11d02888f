//! What a merge needs: each manoeuvre's conflict area (the directions of main-road traffic its
//! path crosses) and clearing time (how long the merging road user occupies that area, from
//! start to clear), and the decision's horizon built from them and from where the robot
//! stands. The one definition the decision, the campaign, the chain and SUMO all use: nothing
//! else in the workspace holds a horizon of its own.
//!
//! The horizon of a merge request (issue 41, replacing the seed paper's single τ_th):
//!
//!   horizon = clearing time (the manoeuvre's) + reach (the robot's time to its blocking
//!             position from where it is now) + gesture (raising STOP once there)
//!
//! A PASS is safe when no road user can enter the conflict area within the clearing time after
//! the user starts; the robot's reach and gesture are added because a STOP decided now shows
//! only that much later, and a user who reads PASS until then may still start.

use std::time::Instant;

use serde::Deserialize;
pub use v2x::merge::Manoeuvre;
use v2x::problems::Problems;

/// Which side of the road traffic keeps to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum DrivingSide {
    #[default]
    Right,
    Left,
}

/// `[manoeuvre]`: the site's clearing times (s). The defaults are the time a slow starter
/// occupies the conflict area of a two-lane road (3.5 m lanes) from standing at the line:
/// vehicles at 1.1 m/s² (the low end of the mean accelerations of starting passenger cars
/// measured by Long, "Acceleration characteristics of starting vehicles", TRR 1737, 2000; a
/// slow starter occupies the area longest), over their path through it plus their length
/// (4.5 m): a turn into the near lane ≈ 10 m → √(2·10/1.1) = 4.3 s; a turn across the near
/// lane into the far one ≈ 15 m → 5.2 s; straight across ≈ 11.5 m → 4.6 s. A pedestrian walks
/// at 1.2 m/s (the walking speed the MUTCD used for crossing times until 2009; older and
/// slower walkers need a site value) after 2 s to start: 2 + 7 / 1.2 = 7.8 s. A cyclist
/// starts at 1 m/s² (the campaign's cyclist bound) over 7 m plus 1.8 m of bicycle: 4.2 s.
/// These are not the critical headways of the HCM, which are the gaps drivers accept, not
/// the time they occupy the area. A site with wider lanes or a steep side road measures its
/// own.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ManoeuvreSection {
    /// Right-hand traffic: a right turn joins the near lane with its traffic and crosses
    /// nothing else; left-hand traffic: the left turn does.
    pub driving_side: DrivingSide,
    pub right_turn_s: f64,
    pub left_turn_s: f64,
    pub crossing_s: f64,
    pub pedestrian_crossing_s: f64,
    pub cyclist_crossing_s: f64,
}

impl Default for ManoeuvreSection {
    fn default() -> Self {
        Self {
            driving_side: DrivingSide::Right,
            right_turn_s: 4.3,
            left_turn_s: 5.2,
            crossing_s: 4.6,
            pedestrian_crossing_s: 7.8,
            cyclist_crossing_s: 4.2,
        }
    }
}

impl ManoeuvreSection {
    pub fn validate(&self, out: &mut Problems) {
        for m in Manoeuvre::ALL {
            let v = self.clearing_s(m);
            out.require(
                v > 0.0 && v <= 60.0,
                format!("manoeuvre.{}_s", m.name()),
                v,
                "must be a clearing time in (0, 60] s",
            );
        }
    }

    pub fn clearing_s(&self, m: Manoeuvre) -> f64 {
        match m {
            Manoeuvre::RightTurn => self.right_turn_s,
            Manoeuvre::LeftTurn => self.left_turn_s,
            Manoeuvre::Crossing => self.crossing_s,
            Manoeuvre::PedestrianCrossing => self.pedestrian_crossing_s,
            Manoeuvre::CyclistCrossing => self.cyclist_crossing_s,
        }
    }
}

/// The directions of travel (along the road line: +1 = the direction its x grows) whose
/// traffic a manoeuvre's path crosses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Directions {
    pub increasing: bool,
    pub decreasing: bool,
}

impl Directions {
    pub const BOTH: Directions = Directions { increasing: true, decreasing: true };

    /// Whether a road user whose conflict direction is `dir` (None = it may be either)
    /// matters.
    pub fn includes(&self, dir: Option<f64>) -> bool {
        match dir {
            Some(d) if d > 0.0 => self.increasing,
            Some(d) if d < 0.0 => self.decreasing,
            _ => self.increasing || self.decreasing,
        }
    }

    pub fn only(dir: f64) -> Directions {
        Directions { increasing: dir > 0.0, decreasing: dir < 0.0 }
    }
}

/// One manoeuvre as this site defines it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConflictArea {
    /// `None` = the request did not say (taken as the most demanding).
    pub manoeuvre: Option<Manoeuvre>,
    pub directions: Directions,
    pub clearing_s: f64,
}

/// The site's manoeuvres: the `[manoeuvre]` table with the map's geometry.
#[derive(Debug, Clone)]
pub struct Manoeuvres {
    section: ManoeuvreSection,
    /// The direction of travel of the lane next to the gate.
    near_lane_direction: f64,
}

impl Manoeuvres {
    /// `robot_lateral_m`: the robot's (the gate's) offset from the road line, positive to the
    /// left of the line's direction ([`crate::geo::RoadLine::project`]).
    pub fn new(section: ManoeuvreSection, robot_lateral_m: f64) -> Self {
        // Right-hand traffic drives on the right of its direction: the lane on the robot's
        // side carries traffic in the line's direction when the robot stands to its right.
        let robot_on_right = robot_lateral_m < 0.0;
        let near = match (section.driving_side, robot_on_right) {
            (DrivingSide::Right, true) | (DrivingSide::Left, false) => 1.0,
            _ => -1.0,
        };
        Self { section, near_lane_direction: near }
    }

    pub fn near_lane_direction(&self) -> f64 {
        self.near_lane_direction
    }

    pub fn section(&self) -> &ManoeuvreSection {
        &self.section
    }

    /// `m`'s conflict area; `None` = the most demanding of the site's manoeuvres (every
    /// direction, the longest clearing time).
    pub fn area(&self, m: Option<Manoeuvre>) -> ConflictArea {
        let Some(m) = m else {
            let clearing_s = Manoeuvre::ALL.iter().map(|&m| self.section.clearing_s(m)).fold(0.0, f64::max);
            return ConflictArea { manoeuvre: None, directions: Directions::BOTH, clearing_s };
        };
        let joins_near_lane_only = matches!(
            (self.section.driving_side, m),
            (DrivingSide::Right, Manoeuvre::RightTurn) | (DrivingSide::Left, Manoeuvre::LeftTurn)
        );
        let directions =
            if joins_near_lane_only { Directions::only(self.near_lane_direction) } else { Directions::BOTH };
        ConflictArea { manoeuvre: Some(m), directions, clearing_s: self.section.clearing_s(m) }
    }
}

/// `[decision]`'s keys on where the robot stands: the walk from standby to its blocking
/// position, the gesture, and how long it stays in place after the last merge.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlacementParams {
    pub standby_to_block_s: f64,
    pub gesture_s: f64,
    pub stay_in_place_s: f64,
}

/// Where the robot stands, as far as its horizon is concerned: it walks to its blocking
/// position (at the lane's edge by the gate) as soon as a merge is signalled, stays there
/// while merges go on and `stay_in_place_s` after the last one, then returns to standby. From
/// standby it needs the whole walk; once in place none.
#[derive(Debug, Clone)]
pub struct Placement {
    p: PlacementParams,
    /// When the walk to the blocking position began (None = at standby, or on its way back).
    walking_since: Option<Instant>,
    last_merge: Option<Instant>,
}

impl Placement {
    pub fn new(p: PlacementParams) -> Self {
        Self { p, walking_since: None, last_merge: None }
    }

    /// The robot's time to reach its blocking position at `now` (s); call once per cycle.
    pub fn reach_s(&mut self, now: Instant, merging: bool) -> f64 {
        if merging {
            self.last_merge = Some(now);
            self.walking_since.get_or_insert(now);
        } else if self
            .last_merge
            .is_none_or(|t| now.saturating_duration_since(t).as_secs_f64() > self.p.stay_in_place_s)
        {
            // Back to standby (or on its way there): the whole walk again.
            self.walking_since = None;
        }
        match self.walking_since {
            Some(t) => (self.p.standby_to_block_s - now.saturating_duration_since(t).as_secs_f64()).max(0.0),
            None => self.p.standby_to_block_s,
        }
    }

    pub fn gesture_s(&self) -> f64 {
        self.p.gesture_s
    }
}

/// The horizon of one cycle and what it is made of (the log line carries it).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Horizon {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub manoeuvre: Option<Manoeuvre>,
    pub clearing_s: f64,
    pub reach_s: f64,
    pub gesture_s: f64,
}

impl Horizon {
    pub fn total_s(&self) -> f64 {
        self.clearing_s + self.reach_s + self.gesture_s
    }
}

/// One line of every manoeuvre's horizon, in place and from standby (the start log and
/// `moderator check`).
pub fn describe(m: &ManoeuvreSection, p: &PlacementParams) -> String {
    Manoeuvre::ALL
        .iter()
        .map(|&k| {
            let c = m.clearing_s(k);
            format!(
                "{} {:.1} s ({:.1} s from standby)",
                k.name(),
                c + p.gesture_s,
                c + p.gesture_s + p.standby_to_block_s
            )
        })
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn a_right_turn_crosses_the_near_lane_only_and_unknown_is_the_most_demanding() {
        // The robot stands right of the line's direction: the near lane carries +x traffic.
        let m = Manoeuvres::new(ManoeuvreSection::default(), -8.0);
        let right = m.area(Some(Manoeuvre::RightTurn));
        assert_eq!((right.directions, right.clearing_s), (Directions::only(1.0), 4.3));
        assert!(right.directions.includes(Some(1.0)) && !right.directions.includes(Some(-1.0)));
        assert!(right.directions.includes(None), "a road user of unknown direction counts");
        assert_eq!(m.area(Some(Manoeuvre::LeftTurn)).directions, Directions::BOTH);
        let unknown = m.area(None);
        assert_eq!((unknown.directions, unknown.clearing_s), (Directions::BOTH, 7.8));
        // On the other side of the road, or in left-hand traffic, the near lane runs −x.
        assert_eq!(Manoeuvres::new(ManoeuvreSection::default(), 8.0).near_lane_direction(), -1.0);
        let left_hand = ManoeuvreSection { driving_side: DrivingSide::Left, ..Default::default() };
        let m = Manoeuvres::new(left_hand, -8.0);
        assert_eq!(m.area(Some(Manoeuvre::LeftTurn)).directions, Directions::only(-1.0));
        assert_eq!(m.area(Some(Manoeuvre::RightTurn)).directions, Directions::BOTH);
    }

    #[test]
    fn the_horizon_shrinks_as_the_robot_reaches_its_place_and_grows_when_it_returns() {
        let p = PlacementParams { standby_to_block_s: 3.0, gesture_s: 0.5, stay_in_place_s: 10.0 };
        let mut pl = Placement::new(p);
        let t0 = Instant::now();
        assert_eq!(pl.reach_s(t0, false), 3.0, "at standby: the whole walk");
        assert_eq!(pl.reach_s(t0, true), 3.0, "the walk begins with the request");
        assert!((pl.reach_s(t0 + Duration::from_secs(1), true) - 2.0).abs() < 1e-9);
        assert_eq!(pl.reach_s(t0 + Duration::from_secs(4), true), 0.0, "in place");
        // Merges pause: it stays in place for 10 s, then walks back.
        assert_eq!(pl.reach_s(t0 + Duration::from_secs(9), false), 0.0);
        assert_eq!(pl.reach_s(t0 + Duration::from_secs(15), false), 3.0);
        let h = Horizon { manoeuvre: Some(Manoeuvre::RightTurn), clearing_s: 4.3, reach_s: 0.0, gesture_s: 0.5 };
        assert!((h.total_s() - 4.8).abs() < 1e-12);
    }
}
