//! The whole campaign: scenarios in parallel, the report by condition, its markdown and plot,
//! and replaying one scenario.

use super::*;

// ---------------------------------------------------------------- the campaign

#[derive(Debug, Clone, Serialize)]
pub struct ConditionRow {
    pub condition: String,
    pub bin: String,
    pub scenarios: usize,
    pub unsafe_pass_scenarios: usize,
    pub unsafe_pass_scenarios_beyond: usize,
    pub unsafe_pass_scenarios_occlusion: usize,
    pub false_stop_share: Option<f64>,
    pub availability: Option<f64>,
    /// The oracle's availability on the same scenarios (the product's threat model on the
    /// true states), and the robot's over it.
    pub availability_oracle: Option<f64>,
    pub availability_ratio: Option<f64>,
    pub min_warning_margin_s: Option<f64>,
}

/// Unsafe PASS per million merge requests (decision cycles with a merge signalled), over the
/// scenarios with one excursion kind beyond the robot's envelope.
#[derive(Debug, Clone, Serialize)]
pub struct ExcursionRow {
    pub excursion: String,
    pub scenarios: usize,
    pub requests: u64,
    pub unsafe_requests: u64,
    pub unsafe_pass_per_million_requests: Option<f64>,
    pub unsafe_pass_scenarios: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct CampaignReport {
    pub scenarios: usize,
    pub seed: u64,
    pub unsafe_pass_scenarios: usize,
    pub unsafe_pass_s: f64,
    pub unsafe_pass_scenarios_beyond: usize,
    pub unsafe_pass_s_beyond: f64,
    /// Scenarios within confidence but for an occlusion of a road user the pole had
    /// perceived, and their unsafe PASS (object permanence must hold STOP through these).
    pub scenarios_occlusion: usize,
    pub unsafe_pass_scenarios_occlusion: usize,
    pub unsafe_pass_s_occlusion: f64,
    pub scenarios_beyond: usize,
    /// Of the scenarios beyond their stated confidence, how many showed STOP through all of
    /// their merge requests (the fail-safe held).
    pub beyond_all_requests_stopped: usize,
    pub min_warning_margin_s: Option<f64>,
    pub p5_warning_margin_s: Option<f64>,
    pub false_stop_share: Option<f64>,
    /// The same over the scenarios within their stated confidence only (the fail-safe STOPs
    /// of the others are false by construction when no one comes).
    pub false_stop_share_within: Option<f64>,
    pub availability: Option<f64>,
    pub availability_within: Option<f64>,
    /// The oracle: the product's own threat model, zone and horizons on the true states (no
    /// latency, no loss, no error) — what the robot's envelope and horizons allow at best.
    pub availability_oracle: Option<f64>,
    /// availability / availability_oracle.
    pub availability_ratio: Option<f64>,
    /// Merge requests (decision cycles with a merge signalled) and unsafe PASS per million
    /// of them, over every scenario.
    pub requests: u64,
    pub unsafe_pass_per_million_requests: Option<f64>,
    /// The same per excursion kind beyond the robot's envelope (`none`: scenarios with none).
    pub by_excursion: Vec<ExcursionRow>,
    pub runtime_s: f64,
    pub targets: Targets,
    pub by_condition: Vec<ConditionRow>,
    /// Replayable files of the scenarios with an unsafe PASS.
    pub failing: Vec<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Targets {
    pub zero_unsafe_pass_within_confidence: bool,
    pub zero_unsafe_pass_in_occlusion: bool,
    pub availability_at_least_85pct_of_the_oracle: bool,
    pub oracle_availability_at_least_85pct: bool,
    pub false_stop_share_at_most_10pct: bool,
    pub runtime_per_10000_s: f64,
    pub runtime_10000_within_60s: bool,
}

pub(super) fn percentile(mut v: Vec<f64>, p: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let rank = ((p / 100.0) * v.len() as f64).ceil().max(1.0) as usize;
    Some(v[rank.min(v.len()) - 1])
}

pub(super) fn share(num: f64, den: f64) -> Option<f64> {
    (den > 0.0).then(|| (num / den * 10_000.0).round() / 10_000.0)
}

/// Runs scenarios `0..n` of `seed` on `threads` threads.
pub fn run_all(
    cfg: &CampaignConfig,
    n: u64,
    seed: u64,
    threads: usize,
) -> anyhow::Result<Vec<(Scenario, ScenarioResult)>> {
    let robot = cfg.robot_config()?;
    let threads = threads.clamp(1, 64) as u64;
    let parts: Vec<anyhow::Result<Vec<(Scenario, ScenarioResult)>>> = std::thread::scope(|sc| {
        let handles: Vec<_> = (0..threads)
            .map(|k| {
                let robot = &robot;
                sc.spawn(move || {
                    let mut out = Vec::new();
                    let mut i = k;
                    while i < n {
                        let s = Scenario::sample(cfg, seed, i);
                        let r = run_scenario(&s, cfg, robot, None).with_context(|| format!("scenario {i}"))?;
                        out.push((s, r));
                        i += threads;
                    }
                    Ok(out)
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap_or_else(|_| Err(anyhow!("a campaign thread panicked")))).collect()
    });
    let mut all = Vec::with_capacity(n as usize);
    for p in parts {
        all.extend(p?);
    }
    all.sort_by_key(|(s, _)| s.index);
    Ok(all)
}

/// Scores the results; writes the failing scenarios into `out`/failing.
pub fn report(
    results: &[(Scenario, ScenarioResult)],
    seed: u64,
    runtime_s: f64,
    out: Option<&Path>,
) -> anyhow::Result<CampaignReport> {
    let within = |r: &ScenarioResult| r.beyond.is_empty() && !r.occlusion;
    let occlusion = |r: &ScenarioResult| r.beyond.is_empty() && r.occlusion;
    let unsafe_within: Vec<&(Scenario, ScenarioResult)> =
        results.iter().filter(|(_, r)| r.unsafe_pass_s > 0.0 && within(r)).collect();
    let unsafe_occlusion: Vec<&(Scenario, ScenarioResult)> =
        results.iter().filter(|(_, r)| r.unsafe_pass_s > 0.0 && occlusion(r)).collect();
    let unsafe_beyond: Vec<&(Scenario, ScenarioResult)> =
        results.iter().filter(|(_, r)| r.unsafe_pass_s > 0.0 && !r.beyond.is_empty()).collect();
    let mut failing = Vec::new();
    if let Some(dir) = out {
        let dir = dir.join("failing");
        std::fs::create_dir_all(&dir).with_context(|| format!("campaign --out {}", dir.display()))?;
        for (s, r) in unsafe_within.iter().chain(unsafe_occlusion.iter()).chain(unsafe_beyond.iter()) {
            let p: PathBuf = dir.join(format!("scenario-{}-{}.json", s.seed, s.index));
            std::fs::write(&p, serde_json::to_string_pretty(&serde_json::json!({"scenario": s, "result": r}))?)?;
            failing.push(p.display().to_string());
        }
    }
    if let Some(dir) = out {
        let lines: Vec<String> = results.iter().map(|(_, r)| serde_json::to_string(r)).collect::<Result<_, _>>()?;
        std::fs::write(dir.join("results.jsonl"), lines.join("\n") + "\n")?;
    }
    let margins: Vec<f64> = results.iter().flat_map(|(_, r)| r.warning_margins_s.iter().copied()).collect();
    // (+ 0.0: an empty float sum is −0.0.)
    let sum = |f: fn(&ScenarioResult) -> f64| results.iter().map(|(_, r)| f(r)).sum::<f64>() + 0.0;
    let sum_within =
        |f: fn(&ScenarioResult) -> f64| results.iter().filter(|(_, r)| within(r)).map(|(_, r)| f(r)).sum::<f64>() + 0.0;
    let false_stop_share = share(sum(|r| r.false_stop_s), sum(|r| r.stop_s));
    let n = results.len();
    let beyond: Vec<&ScenarioResult> = results.iter().map(|(_, r)| r).filter(|r| !r.beyond.is_empty()).collect();
    let availability = share(sum(|r| r.pass_on_safe_request_s), sum(|r| r.safe_request_s));
    let availability_oracle = share(sum(|r| r.oracle_pass_on_safe_request_s), sum(|r| r.safe_request_s));
    let requests: u64 = results.iter().map(|(_, r)| r.request_cycles).sum();
    let unsafe_requests: u64 = results.iter().map(|(_, r)| r.unsafe_cycles).sum();
    let runtime_per_10000_s = if n > 0 { runtime_s * 10_000.0 / n as f64 } else { 0.0 };
    Ok(CampaignReport {
        scenarios: n,
        seed,
        unsafe_pass_scenarios: unsafe_within.len(),
        unsafe_pass_s: (unsafe_within.iter().map(|(_, r)| r.unsafe_pass_s).sum::<f64>() * 1000.0).round() / 1000.0
            + 0.0,
        unsafe_pass_scenarios_beyond: unsafe_beyond.len(),
        unsafe_pass_s_beyond: (unsafe_beyond.iter().map(|(_, r)| r.unsafe_pass_s).sum::<f64>() * 1000.0).round()
            / 1000.0
            + 0.0,
        scenarios_occlusion: results.iter().filter(|(_, r)| occlusion(r)).count(),
        unsafe_pass_scenarios_occlusion: unsafe_occlusion.len(),
        unsafe_pass_s_occlusion: (unsafe_occlusion.iter().map(|(_, r)| r.unsafe_pass_s).sum::<f64>() * 1000.0).round()
            / 1000.0
            + 0.0,
        scenarios_beyond: beyond.len(),
        beyond_all_requests_stopped: beyond
            .iter()
            .filter(|r| r.request_s > 0.0 && (r.stop_during_request_s - r.request_s).abs() < 1e-6)
            .count(),
        min_warning_margin_s: margins.iter().copied().reduce(f64::min),
        p5_warning_margin_s: percentile(margins, 5.0),
        false_stop_share,
        false_stop_share_within: share(sum_within(|r| r.false_stop_s), sum_within(|r| r.stop_s)),
        availability,
        availability_within: share(sum_within(|r| r.pass_on_safe_request_s), sum_within(|r| r.safe_request_s)),
        availability_oracle,
        availability_ratio: availability.zip(availability_oracle).and_then(|(a, o)| share(a, o)),
        requests,
        unsafe_pass_per_million_requests: per_million(unsafe_requests, requests),
        by_excursion: by_excursion(results),
        runtime_s: (runtime_s * 1000.0).round() / 1000.0,
        targets: Targets {
            zero_unsafe_pass_within_confidence: unsafe_within.is_empty(),
            zero_unsafe_pass_in_occlusion: unsafe_occlusion.is_empty(),
            availability_at_least_85pct_of_the_oracle: availability
                .zip(availability_oracle)
                .is_some_and(|(a, o)| a >= 0.85 * o),
            oracle_availability_at_least_85pct: availability_oracle.is_some_and(|o| o >= 0.85),
            false_stop_share_at_most_10pct: false_stop_share.is_none_or(|s| s <= 0.10),
            runtime_per_10000_s: (runtime_per_10000_s * 10.0).round() / 10.0,
            runtime_10000_within_60s: runtime_per_10000_s <= 60.0,
        },
        by_condition: by_condition(results),
        failing,
    })
}

fn per_million(n: u64, of: u64) -> Option<f64> {
    (of > 0).then(|| (n as f64 / of as f64 * 1e6 * 10.0).round() / 10.0)
}

/// Unsafe PASS per million requests per excursion kind (a scenario counts for each kind it
/// has), and `none` for the scenarios with none.
pub(super) fn by_excursion(results: &[(Scenario, ScenarioResult)]) -> Vec<ExcursionRow> {
    let mut kinds: Vec<String> = results.iter().flat_map(|(_, r)| r.excursions.iter().cloned()).collect();
    kinds.sort();
    kinds.dedup();
    kinds.insert(0, "none".into());
    kinds
        .into_iter()
        .map(|k| {
            let sel: Vec<&ScenarioResult> = results
                .iter()
                .map(|(_, r)| r)
                .filter(|r| if k == "none" { r.excursions.is_empty() } else { r.excursions.contains(&k) })
                .collect();
            let requests = sel.iter().map(|r| r.request_cycles).sum();
            let unsafe_requests = sel.iter().map(|r| r.unsafe_cycles).sum();
            ExcursionRow {
                excursion: k,
                scenarios: sel.len(),
                requests,
                unsafe_requests,
                unsafe_pass_per_million_requests: per_million(unsafe_requests, requests),
                unsafe_pass_scenarios: sel.iter().filter(|r| r.unsafe_pass_s > 0.0).count(),
            }
        })
        .collect()
}

/// The same figures by traffic density (road users), CPM latency, CPM loss and V2X penetration bins.
pub(super) fn by_condition(results: &[(Scenario, ScenarioResult)]) -> Vec<ConditionRow> {
    type Key = fn(&ScenarioResult) -> f64;
    // Latency in thirds of the range drawn (the default distribution's 0.1-0.5 s or a stress
    // file's 0.1-1.5 s), rounded to 0.05 s.
    let lat_max = results.iter().map(|(_, r)| r.cpm_latency_s).fold(0.0, f64::max);
    let third = ((lat_max / 3.0) / 0.05).ceil().max(1.0) * 0.05;
    let lat = [0.0, third, 2.0 * third, 3.0 * third];
    let lat = lat.map(|v| (v * 100.0).round() / 100.0);
    let conditions: [(&str, Key, [f64; 4]); 4] = [
        // Traffic density: road users in the scenario.
        ("road_users", |r| r.road_users as f64, [1.0, 3.0, 5.0, 20.0]),
        ("cpm_latency_s", |r| r.cpm_latency_s, lat),
        ("cpm_loss", |r| r.cpm_loss, [0.0, 0.15, 0.3, 0.5]),
        ("v2x_penetration", |r| r.penetration, [0.0, 0.34, 0.67, 1.0]),
    ];
    let mut rows = Vec::new();
    for (name, key, edges) in conditions {
        for b in 0..3 {
            let (lo, hi) = (edges[b], edges[b + 1]);
            let sel: Vec<&ScenarioResult> = results
                .iter()
                .map(|(_, r)| r)
                .filter(|r| key(r) >= lo && (key(r) < hi || (b == 2 && key(r) <= hi)))
                .collect();
            let sum = |f: fn(&ScenarioResult) -> f64| sel.iter().map(|r| f(r)).sum::<f64>();
            rows.push(ConditionRow {
                condition: name.into(),
                bin: format!("[{lo}, {hi}{}", if b == 2 { "]" } else { ")" }),
                scenarios: sel.len(),
                unsafe_pass_scenarios: sel
                    .iter()
                    .filter(|r| r.unsafe_pass_s > 0.0 && r.beyond.is_empty() && !r.occlusion)
                    .count(),
                unsafe_pass_scenarios_occlusion: sel
                    .iter()
                    .filter(|r| r.unsafe_pass_s > 0.0 && r.beyond.is_empty() && r.occlusion)
                    .count(),
                unsafe_pass_scenarios_beyond: sel
                    .iter()
                    .filter(|r| r.unsafe_pass_s > 0.0 && !r.beyond.is_empty())
                    .count(),
                false_stop_share: share(sum(|r| r.false_stop_s), sum(|r| r.stop_s)),
                availability: share(sum(|r| r.pass_on_safe_request_s), sum(|r| r.safe_request_s)),
                availability_oracle: share(sum(|r| r.oracle_pass_on_safe_request_s), sum(|r| r.safe_request_s)),
                availability_ratio: share(sum(|r| r.pass_on_safe_request_s), sum(|r| r.oracle_pass_on_safe_request_s)),
                min_warning_margin_s: sel.iter().flat_map(|r| r.warning_margins_s.iter().copied()).reduce(f64::min),
            });
        }
    }
    rows
}

/// Markdown table of the report (README and RESULTS.md).
pub fn markdown(r: &CampaignReport) -> String {
    let f = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.3}"));
    let mut s = format!(
        "| figure | value |\n|---|---|\n| scenarios | {} (seed {}) |\n| unsafe PASS, within stated confidence | {} scenarios, {:.2} s |\n| unsafe PASS, occlusion of a perceived road user | {} of {} scenarios, {:.2} s |\n| scenarios beyond confidence / stale limit | {} ({} of them STOPped through every merge request) |\n| unsafe PASS, beyond | {} scenarios, {:.2} s |\n| warning margin min / p5 | {} / {} s |\n| false STOP share, all / within confidence | {} / {} |\n| availability, all / within confidence | {} / {} |\n| availability of the oracle / robot over oracle | {} / {} |\n| unsafe PASS per 10⁶ merge requests | {} of {} requests |\n| runtime | {:.1} s ({:.1} s per 10,000) |\n\n",
        r.scenarios, r.seed, r.unsafe_pass_scenarios, r.unsafe_pass_s, r.unsafe_pass_scenarios_occlusion, r.scenarios_occlusion, r.unsafe_pass_s_occlusion, r.scenarios_beyond, r.beyond_all_requests_stopped, r.unsafe_pass_scenarios_beyond, r.unsafe_pass_s_beyond,
        f(r.min_warning_margin_s), f(r.p5_warning_margin_s), f(r.false_stop_share), f(r.false_stop_share_within), f(r.availability), f(r.availability_within), f(r.availability_oracle), f(r.availability_ratio), f(r.unsafe_pass_per_million_requests), r.requests, r.runtime_s, r.targets.runtime_per_10000_s
    );
    s.push_str("| excursion beyond the envelope | scenarios | requests | unsafe PASS per 10⁶ requests | scenarios with an unsafe PASS |\n|---|---|---|---|---|\n");
    for e in &r.by_excursion {
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} |\n",
            e.excursion,
            e.scenarios,
            e.requests,
            f(e.unsafe_pass_per_million_requests),
            e.unsafe_pass_scenarios
        ));
    }
    s.push('\n');
    s.push_str("| condition | bin | scenarios | unsafe PASS (within / occlusion / beyond) | false STOP share | availability | oracle's | min margin (s) |\n|---|---|---|---|---|---|---|---|\n");
    for c in &r.by_condition {
        s.push_str(&format!(
            "| {} | {} | {} | {} / {} / {} | {} | {} | {} | {} |\n",
            c.condition,
            c.bin,
            c.scenarios,
            c.unsafe_pass_scenarios,
            c.unsafe_pass_scenarios_occlusion,
            c.unsafe_pass_scenarios_beyond,
            f(c.false_stop_share),
            f(c.availability),
            f(c.availability_oracle),
            f(c.min_warning_margin_s)
        ));
    }
    s
}

/// Bar charts of false STOP share and availability by condition bin.
pub fn plot(r: &CampaignReport, path: &Path) -> anyhow::Result<()> {
    use plotters::prelude::*;
    let draw = |labels: bool| -> Result<(), Box<dyn std::error::Error>> {
        let root = BitMapBackend::new(path, (1600, 420)).into_drawing_area();
        root.fill(&WHITE)?;
        let panels = root.split_evenly((1, 4));
        for (panel, cond) in panels.iter().zip(["road_users", "cpm_latency_s", "cpm_loss", "v2x_penetration"]) {
            let rows: Vec<&ConditionRow> = r.by_condition.iter().filter(|c| c.condition == cond).collect();
            let mut b = ChartBuilder::on(panel);
            b.margin(12);
            if labels {
                b.caption(format!("by {cond}: false STOP share (red), availability (blue)"), ("sans-serif", 14))
                    .x_label_area_size(30)
                    .y_label_area_size(40);
            }
            let mut chart = b.build_cartesian_2d(0.0..3.0f64, 0.0..1.0f64)?;
            if labels {
                chart.configure_mesh().disable_x_mesh().x_labels(0).draw()?;
                for (i, c) in rows.iter().enumerate() {
                    chart.draw_series(std::iter::once(Text::new(
                        c.bin.clone(),
                        (i as f64 + 0.3, 0.97),
                        ("sans-serif", 13),
                    )))?;
                }
            }
            for (i, c) in rows.iter().enumerate() {
                let x = i as f64;
                if let Some(v) = c.false_stop_share {
                    chart.draw_series(std::iter::once(Rectangle::new(
                        [(x + 0.15, 0.0), (x + 0.45, v)],
                        RED.mix(0.7).filled(),
                    )))?;
                }
                if let Some(v) = c.availability {
                    chart.draw_series(std::iter::once(Rectangle::new(
                        [(x + 0.55, 0.0), (x + 0.85, v)],
                        BLUE.mix(0.7).filled(),
                    )))?;
                }
            }
        }
        root.present()?;
        Ok(())
    };
    crate::kpi::draw_with_fallback(path, draw)
}

/// Reads a scenario file written by a campaign (`failing/scenario-*.json`, or a bare scenario).
pub fn read_scenario(path: &Path) -> anyhow::Result<Scenario> {
    let text = std::fs::read_to_string(path).with_context(|| format!("replay {}", path.display()))?;
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| anyhow!("replay {}: {e}", path.display()))?;
    serde_json::from_value(v.get("scenario").cloned().unwrap_or(v))
        .map_err(|e| anyhow!("replay {}: not a campaign scenario: {e}", path.display()))
}

/// Re-runs one scenario; writes its moderator log (`replay-SEED-INDEX.jsonl`) and the scenario
/// into `out`.
pub fn replay(s: &Scenario, cfg: &CampaignConfig, out: Option<&Path>) -> anyhow::Result<ScenarioResult> {
    let robot = cfg.robot_config()?;
    let mut lines = Vec::new();
    let r = run_scenario(s, cfg, &robot, Some(&mut lines))?;
    if let Some(dir) = out {
        std::fs::create_dir_all(dir).with_context(|| format!("--out {}", dir.display()))?;
        std::fs::write(
            dir.join(format!("scenario-{}-{}.json", s.seed, s.index)),
            serde_json::to_string_pretty(&serde_json::json!({"scenario": s, "result": &r}))?,
        )?;
        let p = dir.join(format!("replay-{}-{}.jsonl", s.seed, s.index));
        let mut w = moderator::log::LogWriter::create(&p.display().to_string(), &p)?;
        for l in &lines {
            w.write(l)?;
        }
    }
    Ok(r)
}
