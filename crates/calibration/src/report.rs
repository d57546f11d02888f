//! The wizard's report: the markdown (per-point residuals, every candidate fit with its
//! leave-one-out error, warnings), the calibration file and JSON written out, the overlay of
//! the frame and the fit plot.

use std::path::{Path, PathBuf};

use crate::wizard::Outcome;

/// Markdown report: per-point residuals, RMSE, max error, LOO-CV for every candidate.
pub fn report_markdown(o: &Outcome) -> String {
    let mut s = format!(
        "# Calibration of camera '{}'\n\nChosen: basis {:?}, k = {}; RMSE {:.2} m, max |error| {:.2} m, LOO-CV RMSE {} m over s ∈ [{:.1}, {:.1}] px.\n\n",
        o.file.camera,
        o.chosen.basis,
        o.chosen.order,
        o.chosen.rmse_m,
        o.chosen.max_abs_m,
        o.chosen.loo_rmse_m.map_or("-".into(), |v| format!("{v:.2}")),
        o.s_range.0,
        o.s_range.1
    );
    match (&o.homography, &o.file.ground) {
        (Some(h), Some(g)) => s.push_str(&format!(
            "Ground plane: homography from {} points in {} lane(s), distance {:.1}..{:.1} m along the road; position RMSE {:.2} m, LOO-CV {:.2} m, of which along the road {:.2} m (1-D model: {} m). The pipeline uses the plane (geometry.ground_model = \"line\" selects the 1-D model).\n\n",
            g.points, g.lanes, g.along_min_m, g.along_max_m, h.rmse_m, h.loo_rmse_m, h.loo_along_rmse_m,
            o.chosen.loo_rmse_m.map_or("-".into(), |v| format!("{v:.2}"))
        )),
        _ => s.push_str("Ground plane: none (points in one lane only); the 1-D model places every vehicle in the calibrated lane.\n\n"),
    }
    s.push_str("| model | RMSE (m) | max (m) | LOO-CV (m) | monotonic |\n|---|---|---|---|---|\n");
    for c in &o.candidates {
        s.push_str(&format!(
            "| {:?} k={} | {:.2} | {:.2} | {} | {} |\n",
            c.basis,
            c.order,
            c.rmse_m,
            c.max_abs_m,
            c.loo_rmse_m.map_or("-".into(), |v| format!("{v:.2}")),
            c.monotonic
        ));
    }
    s.push_str(
        "\n| line | u | v | s | along-road distance (m) | fitted (m) | residual (m) |\n|---|---|---|---|---|---|---|\n",
    );
    for p in &o.points {
        s.push_str(&format!(
            "| {} | {:.0} | {:.0} | {:.1} | {:.2} | {:.2} | {:+.2} |\n",
            p.line, p.u, p.v, p.s, p.distance_m, p.fitted_m, p.residual_m
        ));
    }
    if !o.warnings.is_empty() {
        s.push_str("\nWarnings:\n");
        for w in &o.warnings {
            s.push_str(&format!("- {w}\n"));
        }
    }
    s
}

/// Writes the calibration file (with a header comment) and, with `report_dir`, the report,
/// the overlay PNG and the fit plot PNG.
pub fn write_outputs(
    o: &Outcome,
    out: &Path,
    report_dir: Option<&Path>,
    frame: Option<&opencv::core::Mat>,
) -> anyhow::Result<Vec<PathBuf>> {
    use anyhow::Context;
    let mut written = Vec::new();
    let body = toml::to_string(&o.file).context("serialising the calibration")?;
    let text = format!("# Calibration of camera '{}' written by `polecam calibrate`.\n# d = f(s) for the bottom-centre pixel's position s along the reference line.\n{body}", o.file.camera);
    if let Some(dir) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    std::fs::write(out, text).with_context(|| format!("--out {}", out.display()))?;
    written.push(out.to_owned());
    if let Some(dir) = report_dir {
        std::fs::create_dir_all(dir)?;
        let md = dir.join("report.md");
        std::fs::write(&md, report_markdown(o))?;
        let js = dir.join("report.json");
        std::fs::write(&js, serde_json::to_string_pretty(o)?)?;
        written.extend([md, js]);
        if let Some(f) = frame {
            let p = dir.join("overlay.png");
            overlay(o, f, &p)?;
            written.push(p);
        }
        let p = dir.join("fit.png");
        fit_plot(o, &p)?;
        written.push(p);
    }
    Ok(written)
}

/// The frame with the reference line, each point and its residual.
pub fn overlay(o: &Outcome, frame: &opencv::core::Mat, path: &Path) -> anyhow::Result<()> {
    use opencv::core as cv;
    use opencv::{imgcodecs, imgproc, prelude::*};
    let mut img = frame.try_clone()?;
    let pt = |x: f64, y: f64| cv::Point::new(x.round() as i32, y.round() as i32);
    let magenta = cv::Scalar::new(255.0, 0.0, 255.0, 0.0);
    for w in o.file.reference_line.points.windows(2) {
        imgproc::line(&mut img, pt(w[0][0], w[0][1]), pt(w[1][0], w[1][1]), magenta, 2, imgproc::LINE_AA, 0)?;
    }
    for p in &o.points {
        let bad = p.residual_m.abs() > 2.0 * o.chosen.rmse_m.max(0.5);
        let c = if bad { cv::Scalar::new(0.0, 0.0, 255.0, 0.0) } else { cv::Scalar::new(0.0, 200.0, 0.0, 0.0) };
        imgproc::circle(&mut img, pt(p.u, p.v), 4, c, -1, imgproc::LINE_AA, 0)?;
        imgproc::put_text(
            &mut img,
            &format!("{:.1}m {:+.1}", p.distance_m, p.residual_m),
            pt(p.u + 6.0, p.v - 4.0),
            imgproc::FONT_HERSHEY_SIMPLEX,
            0.4,
            c,
            1,
            imgproc::LINE_AA,
            false,
        )?;
    }
    let _ = img.cols();
    imgcodecs::imwrite(path.as_os_str(), &img, &cv::Vector::new())?;
    Ok(())
}

/// s vs d: the measured points, every candidate curve, the chosen one bold.
pub fn fit_plot(o: &Outcome, path: &Path) -> anyhow::Result<()> {
    use plotters::prelude::*;
    let draw = |labels: bool| -> Result<(), Box<dyn std::error::Error>> {
        let root = BitMapBackend::new(path, (900, 560)).into_drawing_area();
        root.fill(&WHITE)?;
        let (s0, s1) = o.s_range;
        let pad = (s1 - s0) * 0.05;
        let d_max = o.points.iter().map(|p| p.distance_m).fold(1.0, f64::max) * 1.1;
        let mut b = ChartBuilder::on(&root);
        b.margin(15);
        if labels {
            b.caption(
                format!("camera {}: distance vs s (chosen {:?} k={})", o.file.camera, o.chosen.basis, o.chosen.order),
                ("sans-serif", 18),
            )
            .x_label_area_size(35)
            .y_label_area_size(50);
        }
        let mut chart = b.build_cartesian_2d((s0 - pad)..(s1 + pad), 0.0..d_max)?;
        if labels {
            chart.configure_mesh().x_desc("s along the reference line (px)").y_desc("distance (m)").draw()?;
        }
        let colours = [RGBColor(150, 150, 150), RGBColor(90, 160, 90), RGBColor(160, 120, 60), RGBColor(120, 90, 170)];
        for (i, c) in o.candidates.iter().enumerate() {
            let m = polecam::geometry::DistanceModel::new(c.coefficients.clone(), c.order, s0, s1)?.with_basis(c.basis);
            let chosen = c.basis == o.chosen.basis && c.order == o.chosen.order;
            let style = if chosen { BLUE.stroke_width(3) } else { colours[i % 4].stroke_width(1) };
            let pts = (0..=200)
                .map(|k| s0 + (s1 - s0) * k as f64 / 200.0)
                .map(|s| (s, m.distance(s).0))
                .filter(|p| p.1.is_finite() && p.1 < d_max * 2.0);
            chart.draw_series(LineSeries::new(pts, style))?;
        }
        chart.draw_series(o.points.iter().map(|p| Circle::new((p.s, p.distance_m), 4, RED.filled())))?;
        root.present()?;
        Ok(())
    };
    draw(true).or_else(|_| draw(false)).map_err(|e| anyhow::anyhow!("fit plot {}: {e}", path.display()))
}
