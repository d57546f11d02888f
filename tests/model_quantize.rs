//! `polecam model quantize` then `polecam model evaluate` (issue 30): YOLOv8n quantized to
//! static INT8 on a few frames of one real video, then its detections checked against the FP32
//! model's by the product's own decoder on frames of two other videos it never saw.
//!
//! Threshold: at least 0.85 of the FP32 detections found again (same class, IoU >= 0.5) and
//! at least 0.85 of the INT8 detections matching one. Measured with these settings (8
//! calibration frames, MinMax): 0.940 / 0.962 on this machine (bench/RESULTS.md 2026-12-21 has
//! the full tool on 32 frames: 0.950 / 0.944); a quantized head or a broken calibration scores
//! near 0, so the test can fail.

mod common;

use std::process::Command;

fn sha256(path: &std::path::Path) -> String {
    let out = Command::new("sha256sum").arg(path).output().expect("sha256sum");
    String::from_utf8_lossy(&out.stdout).split_whitespace().next().unwrap_or("").to_string()
}

#[test]
fn int8_from_a_few_frames_agrees_with_fp32_on_held_back_footage() {
    let dir = tempfile::tempdir().unwrap();
    let videos = common::assets().join("data/videos");
    let fp32 = common::assets().join("models/yolov8n-coco-fp32-dynamic.onnx");
    let int8 = dir.path().join("yolov8n-int8.onnx");
    let q = common::polecam()
        .args([
            "model",
            "quantize",
            "--method",
            "minmax",
            "--calibration-frames",
            "8",
            "--holdback-frames",
            "4",
            "--model",
        ])
        .arg(&fp32)
        .arg("--frames")
        .arg(videos.join("roadside-along-road-1.mp4"))
        .arg("--out")
        .arg(&int8)
        .output()
        .unwrap();
    assert!(q.status.success(), "quantize failed:\n{}", String::from_utf8_lossy(&q.stderr));
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("yolov8n-int8.onnx.json")).unwrap()).unwrap();
    assert_eq!(meta["source_sha256"], sha256(&fp32), "{meta}");
    assert_eq!(meta["method"], "minmax");
    assert_eq!(meta["calibration_frames"].as_array().unwrap().len(), 8, "{meta}");
    // The head's decode stays FP32: the DFL softmax and the class sigmoid among the excluded.
    let excluded: Vec<&str> = meta["excluded_nodes"].as_array().unwrap().iter().filter_map(|v| v.as_str()).collect();
    assert!(excluded.contains(&"/model.22/dfl/Softmax") && excluded.contains(&"/model.22/Sigmoid"), "{excluded:?}");
    assert!(
        !excluded.iter().any(|n| n.contains("cv2.") || n.contains("cv3.")),
        "the head's convolutions are quantized: {excluded:?}"
    );
    let table = std::fs::metadata(dir.path().join("yolov8n-int8.onnx.calibration.flatbuffers")).unwrap();
    assert!(table.len() > 1000, "TensorRT calibration table of {} bytes", table.len());

    let e = common::polecam()
        .args(["model", "evaluate", "--json", "--frames", "16", "--reference"])
        .arg(&fp32)
        .arg(&int8)
        .arg("--footage")
        .arg(videos.join("roadside-along-road-2.mp4"))
        .arg(videos.join("elevated-along-road-1.mp4"))
        .output()
        .unwrap();
    assert!(e.status.success(), "evaluate failed:\n{}", String::from_utf8_lossy(&e.stderr));
    let stdout = String::from_utf8_lossy(&e.stdout);
    let report: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    let m = &report["models"][0];
    let a = &m["agreement"];
    let (r, c, k) =
        (a["reference"].as_f64().unwrap(), a["candidate"].as_f64().unwrap(), a["matched"].as_f64().unwrap());
    assert!(r >= 40.0, "too few FP32 detections on the hold-back footage to judge: {a}");
    assert!(
        k / r >= 0.85 && k / c >= 0.85,
        "INT8 vs FP32 on hold-back frames: recall {:.3} precision {:.3} ({a})\n{stdout}",
        k / r,
        k / c
    );
    assert_eq!(m["detects_nothing"], false);
}
