//! Micro-benchmarks of the per-frame stages (criterion): ROI crop + resize + normalise of a
//! 1280x720 frame, decode + NMS of one [1, 84, 8400] output, tracker update with 50 objects,
//! projection + distance + speed for 50 objects, the camera's image self-diagnosis of a
//! 1280x720 frame. `cargo bench --bench pipeline_stages`.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use polecam::detect::Decoder;
use polecam::geometry::Calibration;
use polecam::roi::{Letterbox, Preprocessor, Rect};
use polecam::track::{IdAllocator, Tracker, TrackerConfig};
use polecam::types::{BBox, CameraId, CaptureTime, Detection, TrackState};

fn frame_1280x720() -> Vec<u8> {
    // A deterministic, textured BGR frame (gradients), so the resize does real work.
    let (w, h) = (1280usize, 720usize);
    let mut f = vec![0u8; w * h * 3];
    for y in 0..h {
        for x in 0..w {
            let i = (y * w + x) * 3;
            f[i] = (x % 256) as u8;
            f[i + 1] = (y % 256) as u8;
            f[i + 2] = ((x + y) % 256) as u8;
        }
    }
    f
}

/// A plausible head output: 8400 anchors, 12 confident boxes (with duplicates for NMS), the
/// rest below threshold.
fn head_output() -> Vec<f32> {
    let n = 8400;
    let mut o = vec![0.001f32; 84 * n];
    for j in 0..n {
        let (cx, cy) = ((j % 80) as f32 * 8.0, (j / 80) as f32 * 6.0);
        o[j] = cx;
        o[n + j] = cy;
        o[2 * n + j] = 40.0;
        o[3 * n + j] = 30.0;
    }
    for k in 0..36 {
        let j = 1000 + (k / 3) * 500 + k % 3; // three neighbouring anchors per object
        o[(4 + 2) * n + j] = 0.6 + 0.01 * (k % 3) as f32;
    }
    o
}

fn dets(frame: usize) -> Vec<Detection> {
    (0..50)
        .map(|i| {
            let x = (i % 10) as f32 * 120.0 + frame as f32 * 2.0;
            let y = (i / 10) as f32 * 130.0 + 20.0;
            Detection {
                bbox: BBox { x1: x, y1: y, x2: x + 60.0, y2: y + 45.0 },
                confidence: 0.8,
                class_id: 2,
                class: Some(v2x::road_class::RoadClass::Car),
                label: "car",
            }
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let frame = frame_1280x720();
    let mut pre = Preprocessor::new(1280, 720, Rect { x: 0, y: 208, width: 1280, height: 512 }, &[], 640, 256).unwrap();
    c.bench_function("roi_crop_resize_normalise_1280x720_to_640x256", |b| {
        b.iter(|| pre.run(black_box(&frame)).unwrap())
    });
    let mut full = Preprocessor::new(1280, 720, Rect::full(1280, 720), &[], 640, 640).unwrap();
    c.bench_function("letterbox_1280x720_to_640x640", |b| b.iter(|| full.run(black_box(&frame)).unwrap()));

    let out = head_output();
    let lb = Letterbox::new(Rect::full(640, 640), 640, 640);
    let mut decoder =
        Decoder::new(0.25, 0.45, &polecam::detect::Labels::coco(), Some(&v2x::road_class::RoadClass::ALL));
    let mut kept = Vec::new();
    c.bench_function("decode_nms_1x84x8400", |b| {
        b.iter(|| decoder.decode(black_box(&out), &[1, 84, 8400], &lb, &mut kept).unwrap())
    });

    let mut tracker = Tracker::new(TrackerConfig::default(), IdAllocator::shared());
    let mut states = Vec::new();
    let frames: Vec<Vec<Detection>> = (0..64).map(dets).collect();
    let mut k = 0usize;
    c.bench_function("tracker_update_50_objects", |b| {
        b.iter(|| {
            tracker.update(black_box(&frames[k % 64]), CaptureTime::now(), &mut states);
            k += 1;
        })
    });

    let cal =
        Calibration::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("calibration/left.toml")).unwrap();
    let boxes: Vec<BBox> = dets(0)
        .iter()
        .map(|d| BBox {
            x1: d.bbox.x1 * 0.4 + 150.0,
            y1: d.bbox.y1 * 0.3 + 110.0,
            x2: d.bbox.x2 * 0.4 + 150.0,
            y2: d.bbox.y2 * 0.3 + 110.0,
        })
        .collect();
    // The project stage as the pipeline runs it: ground model, Kalman filter and gates per track.
    let cal = std::sync::Arc::new(cal);
    let geometry = polecam::geometry::GeometryConfig::default();
    let mut projector =
        polecam::geometry::Projector::new(CameraId { name: "left".into(), sensor_id: 1 }, cal, 90.0, &geometry, 32);
    let start = CaptureTime::now();
    let mut tracks: Vec<TrackState> = boxes
        .iter()
        .enumerate()
        .map(|(i, b)| TrackState {
            track_id: i as u16,
            bbox: *b,
            detection_bbox: *b,
            confidence: 0.8,
            class_id: 2,
            class: Some(v2x::road_class::RoadClass::Car),
            label: "car",
            first_seen: start,
            matched: true,
        })
        .collect();
    let mut objects = Vec::with_capacity(64);
    let mut frame = 0u64;
    c.bench_function("project_distance_speed_50_objects", |b| {
        b.iter(|| {
            frame += 1;
            for t in tracks.iter_mut() {
                t.bbox.y2 += 0.01;
                t.detection_bbox.y2 += 0.01;
            }
            let at = CaptureTime::after(&start, std::time::Duration::from_micros(frame * 40_000));
            projector.project(frame, at, black_box(&tracks), &mut objects);
            black_box(&objects);
        })
    });
    // The camera's self-diagnosis (frozen, dark or covered, blinded), run on every processed
    // frame: two alternating frames so that the frozen test does its whole comparison.
    let mut diagnosis = polecam::capture::diagnosis::ImageDiagnosis::new();
    let (one, other): (Vec<u8>, Vec<u8>) =
        (frame_1280x720(), frame_1280x720().iter().map(|p| p.wrapping_add(1)).collect());
    let mut k = 0i64;
    c.bench_function("image_diagnosis_1280x720", |b| {
        b.iter(|| {
            k += 1;
            let f: &[u8] = if k % 2 == 0 { &one } else { &other };
            let at = CaptureTime::after(&start, std::time::Duration::from_micros(k as u64 * 33_333));
            black_box(diagnosis.observe(black_box(f), 1280, 720, at));
        })
    });
    // The moved-camera check (phase correlation against the reference), which runs every
    // 250 ms of stream time: each call here is one whole comparison.
    let image = {
        use opencv::prelude::*;
        let mut m = opencv::core::Mat::new_rows_cols_with_default(
            720,
            1280,
            opencv::core::CV_8UC3,
            opencv::core::Scalar::all(0.0),
        )
        .unwrap();
        m.data_bytes_mut().unwrap().copy_from_slice(&one);
        m
    };
    let mut alignment = polecam::capture::diagnosis::Alignment::new(80.0);
    let mut j = 0u64;
    c.bench_function("image_alignment_1280x720", |b| {
        b.iter(|| {
            j += 1;
            let at = CaptureTime::after(&start, std::time::Duration::from_micros(j * 250_000));
            black_box(alignment.observe(black_box(&image), at).unwrap());
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
