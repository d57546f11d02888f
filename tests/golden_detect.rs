//! Golden-image tests: `polecam detect --json` against detections computed by an independent
//! reference (tests/golden/reference.py: onnxruntime + numpy + Pillow, none of our code).
//! Same classes; box IoU ≥ 0.95; confidence within 0.02. Detections within 0.02 of the 0.25
//! threshold may fall on either side of it in one implementation, so they need no partner.

mod common;

use std::path::{Path, PathBuf};

use serde::Deserialize;

#[derive(Debug, Deserialize, Clone)]
struct Det {
    class: String,
    class_id: u32,
    confidence: f64,
    bbox: [f64; 4],
}

const THRESHOLD: f64 = 0.25;
const CONF_TOL: f64 = 0.02;
const MIN_IOU: f64 = 0.95;

fn iou(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = iw * ih;
    let union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter;
    if union > 0.0 {
        inter / union
    } else {
        0.0
    }
}

/// Every confident detection on either side has a partner of the same class on the other.
fn compare(case: &str, ours: &[Det], golden: &[Det]) -> Result<(), String> {
    let mut errors = Vec::new();
    let mut used = vec![false; ours.len()];
    for g in golden {
        let best = ours
            .iter()
            .enumerate()
            .filter(|(i, o)| !used[*i] && o.class_id == g.class_id)
            .map(|(i, o)| (i, iou(&o.bbox, &g.bbox), o))
            .max_by(|a, b| a.1.total_cmp(&b.1));
        match best {
            Some((i, v, o)) if v >= MIN_IOU && (o.confidence - g.confidence).abs() <= CONF_TOL => used[i] = true,
            Some((_, v, o)) if g.confidence >= THRESHOLD + CONF_TOL => errors.push(format!(
                "golden {} {:.3} {:?}: best match IoU {v:.3}, confidence {:.3}",
                g.class, g.confidence, g.bbox, o.confidence
            )),
            None if g.confidence >= THRESHOLD + CONF_TOL => {
                errors.push(format!("golden {} {:.3} {:?}: no {} of ours", g.class, g.confidence, g.bbox, g.class))
            }
            _ => {}
        }
    }
    for (i, o) in ours.iter().enumerate() {
        if !used[i] && o.confidence >= THRESHOLD + CONF_TOL {
            errors.push(format!("ours {} {:.3} {:?}: not in the golden file", o.class, o.confidence, o.bbox));
        }
    }
    if errors.is_empty() {
        Ok(())
    } else {
        Err(format!("{case}:\n  {}", errors.join("\n  ")))
    }
}

fn run_detect(model: &Path, image: &Path) -> Vec<Det> {
    let out =
        common::polecam().args(["detect", "--json", "--model"]).arg(model).arg("--image").arg(image).output().unwrap();
    assert!(out.status.success(), "polecam detect {}: {}", image.display(), String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{}: bad JSON ({e}): {}", image.display(), String::from_utf8_lossy(&out.stdout)))
}

/// Inputs by the name the golden files use.
fn inputs(tmp: &Path) -> Vec<(String, PathBuf)> {
    let a = common::assets();
    let mut v = vec![
        ("bus".to_string(), a.join("data/images/bus.jpg")),
        ("zidane".to_string(), a.join("data/images/zidane.jpg")),
    ];
    for (video, idx) in [
        ("roadside-along-road-1", 100),
        ("roadside-along-road-1", 400),
        ("elevated-along-road-1", 100),
        ("elevated-along-road-1", 700),
        ("roadside-along-road-2", 40),
    ] {
        let dest = tmp.join(format!("{video}_f{idx}.png"));
        common::extract_frame(&a.join(format!("data/videos/{video}.mp4")), idx, &dest);
        v.push((format!("{video}_f{idx}"), dest));
    }
    v
}

fn golden_case(model_key: &str, model_file: &str) {
    let tmp = tempfile::tempdir().unwrap();
    let model = common::assets().join("models").join(model_file);
    let mut failures = Vec::new();
    let mut compared = 0;
    for (name, path) in inputs(tmp.path()) {
        let golden_path = common::repo().join(format!("tests/golden/{model_key}__{name}.json"));
        let golden: Vec<Det> = serde_json::from_str(&std::fs::read_to_string(&golden_path).unwrap()).unwrap();
        assert!(!golden.is_empty(), "{} has no detections", golden_path.display());
        let ours = run_detect(&model, &path);
        compared += golden.len();
        if let Err(e) = compare(&format!("{model_key} on {name}"), &ours, &golden) {
            failures.push(e);
        }
    }
    assert!(compared > 20, "too few golden detections ({compared})");
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn yolov8n_matches_reference_on_images_and_video_frames() {
    golden_case("yolov8n", "yolov8n-coco-fp32-dynamic.onnx");
}

#[test]
fn yolo11n_matches_reference_on_images_and_video_frames() {
    golden_case("yolo11n", "yolo11n-coco-fp32-dynamic.onnx");
}

#[test]
fn comparison_catches_a_wrong_box_and_a_wrong_class() {
    let g = vec![Det { class: "car".into(), class_id: 2, confidence: 0.8, bbox: [0.0, 0.0, 100.0, 100.0] }];
    let shifted = vec![Det { bbox: [10.0, 0.0, 110.0, 100.0], ..g[0].clone() }];
    assert!(compare("shift", &shifted, &g).is_err());
    let truck = vec![Det { class: "truck".into(), class_id: 7, ..g[0].clone() }];
    assert!(compare("class", &truck, &g).is_err());
    let conf = vec![Det { confidence: 0.75, ..g[0].clone() }];
    assert!(compare("confidence", &conf, &g).is_err());
    assert!(compare("same", &g, &g).is_ok());
}
