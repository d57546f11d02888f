//! `polecam detect`: one image through the camera path's detector (no tracking).

use std::path::PathBuf;

use anyhow::{anyhow, Context};
use opencv::imgcodecs;
use opencv::prelude::*;

use polecam::detect::ModelConfig;
use polecam::pipeline::{CameraPath, InputSizing};
use polecam::roi::RoiConfig;
use polecam::track::{IdAllocator, TrackerConfig};

#[derive(clap::Args)]
pub struct Args {
    #[arg(long)]
    model: Option<PathBuf>,
    #[arg(long)]
    image: PathBuf,
    /// Print one JSON array instead of a table.
    #[arg(long)]
    json: bool,
    /// Input size WxH for models with dynamic H/W (default: the model's training size).
    #[arg(long, value_parser = parse_wxh)]
    input: Option<(u32, u32)>,
    /// Detect only inside this rectangle "X,Y,W,H" (the ROI), letterboxed into the input.
    #[arg(long, value_parser = parse_rect)]
    roi: Option<(u32, u32, u32, u32)>,
    #[arg(long, default_value_t = 0.25)]
    confidence: f32,
    #[arg(long, default_value_t = 0.45)]
    iou: f32,
    /// libonnxruntime.so.1.* (else ORT_DYLIB_PATH).
    #[arg(long)]
    onnxruntime_library: Option<PathBuf>,
}

fn parse_wxh(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s.split_once('x').ok_or_else(|| format!("'{s}' is not WxH"))?;
    let p = |v: &str| v.trim().parse::<u32>().map_err(|_| format!("'{s}' is not WxH"));
    let (w, h) = (p(w)?, p(h)?);
    if w == 0 || h == 0 || w % 32 != 0 || h % 32 != 0 {
        return Err(format!("'{s}': width and height must be positive multiples of 32"));
    }
    Ok((w, h))
}

fn parse_rect(s: &str) -> Result<(u32, u32, u32, u32), String> {
    let v: Vec<u32> = s
        .split(',')
        .map(|p| p.trim().parse::<u32>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("'{s}' is not X,Y,W,H"))?;
    match v[..] {
        [x, y, w, h] if w > 0 && h > 0 => Ok((x, y, w, h)),
        _ => Err(format!("'{s}' is not X,Y,W,H with positive W and H")),
    }
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let model = a.model.unwrap_or_else(polecam::assets::default_model);
    let img = imgcodecs::imread(a.image.as_os_str(), imgcodecs::IMREAD_COLOR)
        .with_context(|| format!("image {}", a.image.display()))?;
    if img.empty() {
        return Err(anyhow!("image {}: not a readable image file", a.image.display()));
    }
    // Every class, on the CPU: the command compares detectors, not the site's filter.
    let mcfg = ModelConfig {
        execution_providers: vec!["cpu".into()],
        confidence: a.confidence,
        nms_iou: a.iou,
        classes: Vec::new(),
        ..ModelConfig::default()
    };
    let roi = a.roi.map(|(x, y, width, height)| RoiConfig { x, y, width, height, polygon: Vec::new() });
    let mut path = CameraPath::new(
        "detect",
        &model,
        &mcfg,
        a.onnxruntime_library.as_deref(),
        &TrackerConfig::default(),
        IdAllocator::shared(),
        roi,
        InputSizing::Given(a.input),
    )?;
    let (w, h) = (img.cols() as u32, img.rows() as u32);
    let bytes =
        polecam::capture::frame_bytes(&img).ok_or_else(|| anyhow!("image {}: not 8-bit BGR", a.image.display()))?;
    path.detect(bytes, w, h).map_err(|e| anyhow!("--roi / image {}: {e}", a.image.display()))?;
    let dets = path.detections();
    if a.json {
        let arr: Vec<serde_json::Value> = dets
            .iter()
            .map(|d| {
                serde_json::json!({
                    "class": d.label,
                    "class_id": d.class_id,
                    "confidence": (d.confidence as f64 * 1e4).round() / 1e4,
                    "bbox": d.bbox.as_array().map(|v| (v as f64 * 10.0).round() / 10.0),
                })
            })
            .collect();
        println!("{}", serde_json::Value::Array(arr));
    } else {
        let (iw, ih) = path.input_size().unwrap_or_default();
        println!("{} ({}x{} → input {iw}x{ih}, {})", a.image.display(), w, h, path.providers().summary());
        for d in dets {
            let b = d.bbox;
            println!("{:>14} {:.3} [{:.1}, {:.1}, {:.1}, {:.1}]", d.label, d.confidence, b.x1, b.y1, b.x2, b.y2);
        }
    }
    Ok(())
}
