//! The road users both units speak of, in the problem's own words: what a detector's label
//! becomes on the pole (`polecam`'s `[model] labels`), what the CPM carries (CDD V2.2.1
//! `ObjectClass`, see [`crate::cpm::ObjectClassKind`]), what the privacy mask and the merge gate
//! select, and what the robot's threat model bounds. No model's vocabulary lives here: a
//! detector's labels are mapped to these once, where the detector is.

use serde::{Deserialize, Serialize};

/// A class of road user.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RoadClass {
    Pedestrian,
    /// Bicycles, e-bikes and their riders.
    Bicycle,
    /// Motorcycles, mopeds and scooters with their riders.
    Motorcycle,
    /// Passenger cars (M1).
    Car,
    /// Vans and pickups (N1, ≤ 3.5 t): CDD lightTruck.
    Van,
    Bus,
    /// Rigid lorries and articulated trucks (N2/N3): CDD heavyTruck.
    Truck,
}

impl RoadClass {
    pub const ALL: [RoadClass; 7] = [
        RoadClass::Pedestrian,
        RoadClass::Bicycle,
        RoadClass::Motorcycle,
        RoadClass::Car,
        RoadClass::Van,
        RoadClass::Bus,
        RoadClass::Truck,
    ];

    /// The name a config writes (`"pedestrian"`, `"van"`).
    pub fn name(self) -> &'static str {
        match self {
            RoadClass::Pedestrian => "pedestrian",
            RoadClass::Bicycle => "bicycle",
            RoadClass::Motorcycle => "motorcycle",
            RoadClass::Car => "car",
            RoadClass::Van => "van",
            RoadClass::Bus => "bus",
            RoadClass::Truck => "truck",
        }
    }

    pub fn from_name(name: &str) -> Option<RoadClass> {
        RoadClass::ALL.into_iter().find(|c| c.name() == name)
    }

    /// A vulnerable road user (TS 103 300-2): no crumple zone, and its own CPM sub-class.
    pub fn is_vru(self) -> bool {
        matches!(self, RoadClass::Pedestrian | RoadClass::Bicycle | RoadClass::Motorcycle)
    }

    /// A vehicle that carries a number plate (what the privacy mask pixelates besides people).
    pub fn has_plate(self) -> bool {
        matches!(self, RoadClass::Motorcycle | RoadClass::Car | RoadClass::Van | RoadClass::Bus | RoadClass::Truck)
    }
}

impl std::fmt::Display for RoadClass {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_match_serde() {
        for c in RoadClass::ALL {
            assert_eq!(RoadClass::from_name(c.name()), Some(c));
            assert_eq!(serde_json::to_string(&c).unwrap(), format!("\"{}\"", c.name()));
        }
        assert_eq!(RoadClass::from_name("lorry"), None);
        assert!(RoadClass::Pedestrian.is_vru() && !RoadClass::Pedestrian.has_plate());
        assert!(RoadClass::Van.has_plate() && !RoadClass::Van.is_vru());
    }
}
