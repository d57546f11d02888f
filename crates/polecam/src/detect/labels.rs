//! A model's class labels and the road classes they become — mapped once, here at the
//! detector, so that nothing downstream (dimensions, the CPM, privacy, the merge gate) knows
//! any model's vocabulary.
//!
//! The labels come from `[model.labels]` (class index → label) where a site gives them, else
//! from the model's own metadata (Ultralytics writes `names = "{0: 'person', …}"` into every
//! export), else COCO's 80 in the Ultralytics order. Each label becomes a [`RoadClass`] through
//! `[model.road_classes]` (label → road class) where the site says so, else through the
//! vocabulary below (COCO's names and the usual names of other datasets' classes); a label
//! that names no road user (COCO's "dog", "traffic light") is detected but never tracked.

use std::collections::BTreeMap;
use std::sync::Mutex;

use v2x::road_class::RoadClass;
use v2x::sync::Locked;

/// COCO class names, index = class id (the Ultralytics export order): the labels of a model
/// whose metadata has none.
#[rustfmt::skip]
pub const COCO_NAMES: [&str; 80] = [
    "person", "bicycle", "car", "motorcycle", "airplane", "bus", "train", "truck", "boat", "traffic light",
    "fire hydrant", "stop sign", "parking meter", "bench", "bird", "cat", "dog", "horse", "sheep", "cow",
    "elephant", "bear", "zebra", "giraffe", "backpack", "umbrella", "handbag", "tie", "suitcase", "frisbee",
    "skis", "snowboard", "sports ball", "kite", "baseball bat", "baseball glove", "skateboard", "surfboard",
    "tennis racket", "bottle", "wine glass", "cup", "fork", "knife", "spoon", "bowl", "banana", "apple",
    "sandwich", "orange", "broccoli", "carrot", "hot dog", "pizza", "donut", "cake", "chair", "couch",
    "potted plant", "bed", "dining table", "toilet", "tv", "laptop", "mouse", "remote", "keyboard", "cell phone",
    "microwave", "oven", "toaster", "sink", "refrigerator", "book", "clock", "vase", "scissors", "teddy bear",
    "hair drier", "toothbrush",
];

/// The road class a label names, by the built-in vocabulary: the road classes' own names,
/// COCO's, and the names other detection datasets give the same road users (BDD100K, KITTI,
/// UA-DETRAC, Cityscapes, VisDrone, IDD). Case, spaces, `-` and `_` do not matter. COCO's
/// "truck" also holds vans and pickups: a model that tells them apart labels them "van".
pub fn vocabulary(label: &str) -> Option<RoadClass> {
    let key: String = label.trim().to_lowercase().chars().filter(|c| !matches!(c, ' ' | '-' | '_')).collect();
    Some(match key.as_str() {
        "pedestrian" | "person" | "people" | "personsitting" => RoadClass::Pedestrian,
        "bicycle" | "bike" | "cyclist" | "bicyclist" | "rider" => RoadClass::Bicycle,
        "motorcycle" | "motorbike" | "motorcyclist" | "moped" | "scooter" | "motor" => RoadClass::Motorcycle,
        "car" | "automobile" | "passengercar" | "sedan" | "suv" | "taxi" => RoadClass::Car,
        "van" | "minivan" | "pickup" | "pickuptruck" | "lighttruck" => RoadClass::Van,
        "bus" | "coach" | "minibus" => RoadClass::Bus,
        "truck" | "lorry" | "heavytruck" | "trailer" => RoadClass::Truck,
        _ => return None,
    })
}

/// A road class named in a config list (`model.classes`, `merge.classes`): a road class's own
/// name or any label of the vocabulary (`"person"` still means pedestrians).
pub fn road_class_named(name: &str) -> Option<RoadClass> {
    RoadClass::from_name(name).or_else(|| vocabulary(name))
}

/// Labels live as long as the process (the JSON lines and the recording name each object's
/// label): each distinct label is kept once, however often a config is loaded.
pub fn intern(label: &str) -> &'static str {
    static LABELS: Mutex<Vec<&'static str>> = Mutex::new(Vec::new());
    if let Some(i) = COCO_NAMES.iter().position(|&n| n == label) {
        return COCO_NAMES[i];
    }
    let mut all = LABELS.locked();
    if let Some(l) = all.iter().find(|&&l| l == label) {
        return l;
    }
    let l: &'static str = Box::leak(label.to_string().into_boxed_str());
    all.push(l);
    l
}

/// The labels of one model and their road classes, by class index.
#[derive(Debug, Clone, PartialEq)]
pub struct Labels {
    names: Vec<&'static str>,
    road: Vec<Option<RoadClass>>,
    /// Where the labels came from, for the log and `check`.
    pub source: &'static str,
}

impl Labels {
    /// COCO's 80 labels with the vocabulary's road classes.
    pub fn coco() -> Self {
        Self::from_names(COCO_NAMES.iter().map(|s| s.to_string()).collect(), &BTreeMap::new(), "COCO (built in)")
            .expect("COCO's labels map")
    }

    fn from_names(
        names: Vec<String>,
        road_classes: &BTreeMap<String, String>,
        source: &'static str,
    ) -> Result<Self, String> {
        let mut road = Vec::with_capacity(names.len());
        for n in &names {
            road.push(match road_classes.get(n) {
                Some(c) => Some(RoadClass::from_name(c).ok_or_else(|| {
                    format!("model.road_classes.\"{n}\" = \"{c}\": not a road class (one of {})", class_list())
                })?),
                None => vocabulary(n),
            });
        }
        Ok(Self { names: names.iter().map(|n| intern(n)).collect(), road, source })
    }

    /// The labels a model runs with: `[model.labels]`, else the model's metadata (`names`),
    /// else COCO's; `[model.road_classes]` over the vocabulary.
    pub fn for_model(cfg: &super::ModelConfig, metadata_names: Option<&str>) -> Result<Self, String> {
        if let Some(table) = &cfg.labels {
            return Self::from_names(labels_table(table)?, &cfg.road_classes, "[model.labels]");
        }
        match metadata_names.map(parse_ultralytics_names) {
            Some(Ok(names)) => Self::from_names(names, &cfg.road_classes, "the model's metadata"),
            Some(Err(why)) => Err(format!("the model's metadata `names`: {why}; give [model.labels] instead")),
            None => Self::from_names(
                COCO_NAMES.iter().map(|s| s.to_string()).collect(),
                &cfg.road_classes,
                "COCO (the model has no `names` metadata)",
            ),
        }
    }

    pub fn len(&self) -> usize {
        self.names.len()
    }

    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }

    /// The label of class `id` (`"unknown"` past the table).
    pub fn name(&self, id: u32) -> &'static str {
        self.names.get(id as usize).copied().unwrap_or("unknown")
    }

    pub fn road_class(&self, id: u32) -> Option<RoadClass> {
        self.road.get(id as usize).copied().flatten()
    }

    /// The class ids whose road class is one of `classes`.
    pub fn ids_of(&self, classes: &[RoadClass]) -> Vec<(u32, RoadClass)> {
        (0..self.road.len() as u32)
            .filter_map(|i| self.road_class(i).filter(|c| classes.contains(c)).map(|c| (i, c)))
            .collect()
    }

    /// What the privacy mask needs and these labels lack: a pedestrian class, and a class of
    /// plated vehicle. Empty when the mask can work.
    pub fn privacy_gaps(&self) -> Vec<&'static str> {
        let has = |f: fn(RoadClass) -> bool| self.road.iter().flatten().any(|&c| f(c));
        let mut gaps = Vec::new();
        if !has(|c| c == RoadClass::Pedestrian) {
            gaps.push("no label maps to pedestrian: people are not masked");
        }
        if !has(RoadClass::has_plate) {
            gaps.push("no label maps to a plated vehicle: plates are not masked");
        }
        gaps
    }
}

fn class_list() -> String {
    RoadClass::ALL.iter().map(|c| c.name()).collect::<Vec<_>>().join(", ")
}

/// `[model.labels]` (`0 = "person"`) as a dense list: every index from 0 to the largest.
fn labels_table(table: &BTreeMap<String, String>) -> Result<Vec<String>, String> {
    let mut by_index = BTreeMap::new();
    for (k, v) in table {
        let i: usize = k.parse().map_err(|_| format!("model.labels.{k}: a key is a class index (0, 1, …)"))?;
        by_index.insert(i, v.clone());
    }
    let n = by_index.keys().next_back().map_or(0, |&i| i + 1);
    (0..n).map(|i| by_index.remove(&i).ok_or_else(|| format!("model.labels: class index {i} has no label"))).collect()
}

/// Ultralytics' `names` metadata, a Python dict literal: `{0: 'person', 1: "rider's bike"}`.
pub fn parse_ultralytics_names(s: &str) -> Result<Vec<String>, String> {
    let body = s.trim().strip_prefix('{').and_then(|b| b.strip_suffix('}')).ok_or("not a {index: 'label'} dict")?;
    let mut names = BTreeMap::new();
    let mut rest = body.trim();
    while !rest.is_empty() {
        let (index, after) = rest.split_once(':').ok_or("an entry without `:`")?;
        let index: usize = index.trim().parse().map_err(|_| format!("index {:?} is not a number", index.trim()))?;
        let after = after.trim_start();
        let quote = after.chars().next().filter(|c| *c == '\'' || *c == '"').ok_or("a label without quotes")?;
        let mut label = String::new();
        let mut chars = after[1..].char_indices();
        let end = loop {
            match chars.next() {
                Some((_, '\\')) => {
                    if let Some((_, c)) = chars.next() {
                        label.push(c);
                    }
                }
                Some((i, c)) if c == quote => break i + 2,
                Some((_, c)) => label.push(c),
                None => return Err("an unterminated label".into()),
            }
        };
        names.insert(index, label);
        rest = after[end..].trim_start().trim_start_matches(',').trim_start();
    }
    let n = names.len();
    (0..n).map(|i| names.remove(&i).ok_or_else(|| format!("class index {i} has no label"))).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model(extra: &str) -> super::super::ModelConfig {
        toml::from_str(extra).unwrap()
    }

    #[test]
    fn coco_is_the_default_and_maps_six_road_users() {
        let l = Labels::coco();
        assert_eq!((l.len(), l.name(0), l.name(7)), (80, "person", "truck"));
        let road: Vec<(u32, RoadClass)> = l.ids_of(&RoadClass::ALL);
        assert_eq!(
            road,
            vec![
                (0, RoadClass::Pedestrian),
                (1, RoadClass::Bicycle),
                (2, RoadClass::Car),
                (3, RoadClass::Motorcycle),
                (5, RoadClass::Bus),
                (7, RoadClass::Truck)
            ]
        );
        assert_eq!(l.road_class(16), None, "a dog is no road user");
        assert!(l.privacy_gaps().is_empty());
    }

    #[test]
    fn the_ultralytics_metadata_is_read_with_both_quotes() {
        let names = parse_ultralytics_names("{0: 'person', 1: \"rider's bike\", 2: 'auto-rickshaw'}").unwrap();
        assert_eq!(names, ["person", "rider's bike", "auto-rickshaw"]);
        assert!(parse_ultralytics_names("[person]").is_err());
        assert!(parse_ultralytics_names("{0: 'a', 2: 'b'}").unwrap_err().contains("index 1"));
        let from_meta = Labels::for_model(
            &model(""),
            Some(&format!(
                "{{{}}}",
                COCO_NAMES.iter().enumerate().map(|(i, n)| format!("{i}: '{n}'")).collect::<Vec<_>>().join(", ")
            )),
        )
        .unwrap();
        assert_eq!(from_meta.ids_of(&RoadClass::ALL), Labels::coco().ids_of(&RoadClass::ALL));
    }

    #[test]
    fn a_site_table_renames_and_maps_its_own_labels() {
        let cfg = model(
            "[labels]\n0 = \"Pedestrian\"\n1 = \"van\"\n2 = \"auto-rickshaw\"\n3 = \"tractor\"\n4 = \"lorry\"\n\
             [road_classes]\n\"auto-rickshaw\" = \"motorcycle\"\ntractor = \"truck\"\n",
        );
        let l = Labels::for_model(&cfg, Some("{0: 'ignored'}")).unwrap();
        assert_eq!(l.source, "[model.labels]");
        assert_eq!(
            (0..5).map(|i| l.road_class(i)).collect::<Vec<_>>(),
            [RoadClass::Pedestrian, RoadClass::Van, RoadClass::Motorcycle, RoadClass::Truck, RoadClass::Truck]
                .map(Some)
        );
        assert_eq!(l.name(2), "auto-rickshaw");
        let bad = model("[labels]\n0 = \"car\"\n2 = \"bus\"\n");
        assert!(Labels::for_model(&bad, None).unwrap_err().contains("index 1"));
        let bad = model("[labels]\n0 = \"x\"\n[road_classes]\nx = \"tank\"\n");
        assert!(Labels::for_model(&bad, None).unwrap_err().contains("model.road_classes.\"x\""));
    }

    #[test]
    fn a_table_without_people_or_plates_says_what_the_mask_cannot_do() {
        let l = Labels::for_model(&model("[labels]\n0 = \"bicycle\"\n"), None).unwrap();
        assert_eq!(l.privacy_gaps().len(), 2);
        assert_eq!(road_class_named("person"), Some(RoadClass::Pedestrian));
        assert_eq!(road_class_named("van"), Some(RoadClass::Van));
        assert_eq!(road_class_named("tank"), None);
    }
}
