//! One scenario run through the real decision cycle in virtual time, scored every cycle
//! against the road users' true trajectories.

use super::*;

// ---------------------------------------------------------------- one run

/// What one scenario gave.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ScenarioResult {
    pub index: u64,
    pub unsafe_pass_s: f64,
    /// Why the scenario lies beyond its stated confidence / the stale limit (empty = within).
    pub beyond: Vec<String>,
    /// A road user the pole had perceived was hidden from it for a while (an occlusion
    /// episode that began while it was in the camera's range).
    #[serde(default)]
    pub occlusion: bool,
    pub warning_margins_s: Vec<f64>,
    pub stop_s: f64,
    pub false_stop_s: f64,
    pub safe_request_s: f64,
    pub pass_on_safe_request_s: f64,
    pub request_s: f64,
    pub stop_during_request_s: f64,
    pub cpm_latency_s: f64,
    pub cpm_loss: f64,
    pub penetration: f64,
    /// Traffic density: road users in the scenario.
    #[serde(default)]
    pub road_users: usize,
    /// Decision cycles with a merge signalled (merge requests, as the beyond-envelope figure
    /// counts them), and those of them with an unsafe PASS.
    #[serde(default)]
    pub request_cycles: u64,
    #[serde(default)]
    pub unsafe_cycles: u64,
    /// What the oracle (the product's threat model and zone on the true states: no latency,
    /// no loss, no error) showed as PASS of the truly safe request time.
    #[serde(default)]
    pub oracle_pass_on_safe_request_s: f64,
    /// Where the scenario's traffic or messages leave the robot's envelope (the
    /// beyond-envelope campaign's `by_excursion`).
    #[serde(default)]
    pub excursions: Vec<String>,
}

/// A user's zone intervals [enter, leave] (s), from the truth sampled at the step.
pub(super) fn zone_intervals(u: &RoadUser, zod_half: f64, until_s: f64) -> Vec<[f64; 2]> {
    let mut out = Vec::new();
    let mut open: Option<f64> = None;
    let steps = (until_s / STEP_S).ceil() as u64;
    for i in 0..=steps {
        let t = i as f64 * STEP_S;
        let inside = in_scene(u, t).is_some_and(|(x, _)| x.abs() <= zod_half);
        match (inside, open) {
            (true, None) => open = Some(t),
            (false, Some(a)) => {
                out.push([a, t]);
                open = None;
            }
            _ => {}
        }
    }
    if let Some(a) = open {
        out.push([a, f64::INFINITY]);
    }
    out
}

/// Whether a true road user is inside at `t` or enters within `horizon` (s). An interval's end
/// is the first step at which the user was outside again, so it is open: [enter, leave).
/// The SUMO loop scores its trajectories with this too.
pub(crate) fn threat<'a>(intervals: impl IntoIterator<Item = &'a [f64; 2]>, t: f64, horizon: f64) -> bool {
    intervals.into_iter().any(|iv| iv[0] <= t + horizon && iv[1] > t + 1e-9)
}

/// [`threat`] for one manoeuvre: only the road users whose direction of travel its path
/// crosses, within its clearing time (+ `extra_s`).
fn area_threat(s: &Scenario, intervals: &[Vec<[f64; 2]>], area: &ConflictArea, t: f64, extra_s: f64) -> bool {
    s.users
        .iter()
        .zip(intervals)
        .filter(|(u, _)| area.directions.includes(Some(u.direction)))
        .any(|(_, iv)| threat(iv, t, area.clearing_s + extra_s))
}

/// What the threat model knows a class by.
pub(super) fn threat_class(k: Kind) -> ThreatClass {
    match k {
        Kind::Car => ThreatClass::Car,
        Kind::Truck => ThreatClass::HeavyVehicle,
        Kind::Motorcycle => ThreatClass::Motorcycle,
        Kind::Cyclist => ThreatClass::Bicycle,
    }
}

/// The oracle: the product's own zone and threat model on the true states (no latency, no
/// loss, no error; the true acceleration as the current one) — PASS when no road user in the
/// request's directions may enter within its horizon. What no perception can beat with the
/// robot's envelope and horizons.
fn oracle_pass(s: &Scenario, zod: &ZoneOfDanger, m: &ThreatModel, req: &Request, t: f64) -> bool {
    !s.users.iter().any(|u| {
        let Some((x, v)) = in_scene(u, t) else { return false };
        let a = u.accel(t).map(|a| (a * v.signum(), 0.0));
        let w = zod.worst_case_timing(x, 0.0, Some(v), 0.0, a, threat_class(u.kind), m);
        let dir = if zod.contains(x) {
            Some(v.signum()).filter(|_| v.abs() > STOPPED_MPS)
        } else if x < zod.start_m {
            Some(1.0)
        } else {
            Some(-1.0)
        };
        req.directions.includes(dir) && w.t_enter_s.is_some_and(|te| te <= req.horizon_s)
    })
}

pub(super) struct World<'a> {
    s: &'a Scenario,
    cfg: &'a CampaignConfig,
    frame: LocalFrame,
    pole_src: GnSource,
    noise: Rng,
    cpm_queue: VecDeque<(f64, Vec<u8>)>,
    cam_queue: VecDeque<(f64, Vec<u8>, GnSource)>,
    /// Per user: its current object id, that track's CPM reports so far and when it began;
    /// the newest measurement of it delivered, the largest age.
    reports: Vec<(u16, u32, f64)>,
    last_info: Vec<Option<f64>>,
    /// Per user: the earliest measurement of it delivered to the robot.
    first_info: Vec<Option<f64>>,
    max_gap_s: Vec<f64>,
    outliers: u32,
    /// CAM values drawn outside their stated confidence, and those of them from the heavy tail.
    cam_outliers: u32,
    cam_tail: u32,
    sensors: Vec<v2x::cpm::SensorDescription>,
}

impl<'a> World<'a> {
    pub(super) fn new(s: &'a Scenario, cfg: &'a CampaignConfig) -> Self {
        let frame = LocalFrame::new(ORIGIN.0, ORIGIN.1);
        let (plat, plon) = frame.to_wgs84(cfg.pole.position_m, ROAD_NORTH_M + 6.0);
        let n = s.users.len();
        Self {
            s,
            cfg,
            frame,
            pole_src: GnSource::new(1001, cam::station_type::ROAD_SIDE_UNIT, GeoPosition::new(plat, plon)),
            noise: Rng::new(s.noise_seed),
            cpm_queue: VecDeque::new(),
            cam_queue: VecDeque::new(),
            reports: vec![(0, 0, 0.0); n],
            last_info: vec![None; n],
            first_info: vec![None; n],
            max_gap_s: vec![0.0; n],
            outliers: 0,
            cam_outliers: 0,
            cam_tail: 0,
            sensors: crate::pole::pole_sensors(cfg.pole.camera_range_m),
        }
    }

    /// A perception error whose 95 % half-width is `p95` (Gaussian, as measured on the
    /// accuracy bench), or — at the outlier rate — one from a 3× wider Gaussian (heavy tail).
    pub(super) fn error(&mut self, p95: f64) -> f64 {
        let sd = p95 / 1.96;
        if self.noise.chance(self.cfg.pole.outlier_rate) {
            self.outliers += 1;
            3.0 * sd * self.noise.normal()
        } else {
            sd * self.noise.normal()
        }
    }

    /// A CAM value's error: Gaussian with σ = the stated 95 % confidence / 1.96, or — at the
    /// tail rate — 3× wider; one outside the stated confidence is counted (beyond it).
    fn cam_error(&mut self, conf95: f64) -> f64 {
        let sd = conf95 / 1.96;
        let tail = self.noise.chance(self.cfg.v2x.error_tail_rate);
        let e = if tail { 3.0 } else { 1.0 } * sd * self.noise.normal();
        if e.abs() > conf95 {
            self.cam_outliers += 1;
            self.cam_tail += u32::from(tail);
        }
        e
    }

    pub(super) fn cam_of(
        &mut self,
        u: &RoadUser,
        t: f64,
        now_sys: std::time::SystemTime,
    ) -> anyhow::Result<Option<(Vec<u8>, GnSource)>> {
        let Some((x, v)) = in_scene(u, t) else { return Ok(None) };
        let cfg = self.cfg;
        let pc = cfg.v2x.position_confidence_m;
        let (ex, es) = (self.cam_error(pc), self.cam_error(cfg.v2x.speed_confidence_mps));
        let (lat, lon) = self.frame.to_wgs84(x + ex, ROAD_NORTH_M);
        let speed = (v.abs() + es).max(0.0);
        let mut position = GeoPosition::new(lat, lon);
        (position.semi_major_m, position.semi_minor_m) = (pc, pc);
        let c = Cam {
            station_id: 20_000 + u.id as u32,
            station_type: match u.kind {
                Kind::Motorcycle => 4,
                Kind::Truck => 7,
                Kind::Cyclist => 2,
                Kind::Car => cam::station_type::PASSENGER_CAR,
            },
            generation_delta_time: TimestampIts::from_system_time(now_sys).generation_delta_time(),
            position,
            heading_deg: Some(if u.direction > 0.0 { 90.0 } else { 270.0 }),
            heading_confidence_deg: Some(1.0),
            speed_mps: Some(speed),
            speed_confidence_mps: Some(cfg.v2x.speed_confidence_mps),
            length_m: None,
            width_m: None,
            path_history: None,
        };
        Ok(Some((cam::encode_cam(&c)?, GnSource::new(c.station_id, c.station_type, position))))
    }

    pub(super) fn cpm_at(&mut self, t: f64, now_sys: std::time::SystemTime) -> anyhow::Result<Vec<u8>> {
        let (cfg, scenario) = (self.cfg, self.s);
        let p = &cfg.pole;
        let mut objects = Vec::new();
        for (i, u) in scenario.users.iter().enumerate() {
            let Some((x, v)) = in_scene(u, t) else { continue };
            let from_pole = (x - p.position_m).abs();
            if from_pole > p.camera_range_m || scenario.occluded(u.id, t) || self.noise.chance(scenario.camera_miss) {
                continue;
            }
            let conf = (p.position_confidence_pct / 100.0 * from_pole).max(p.min_position_confidence_m);
            let ex = self.error((p.error_p95_pct / 100.0 * from_pole).max(p.error_min_p95_m));
            // A switched id is a new track at the pole: its speed starts again from nothing.
            let object_id = scenario.object_id(u.id, t);
            if self.reports[i].0 != object_id {
                self.reports[i] = (object_id, 0, t);
            }
            self.reports[i].1 += 1;
            let (n, born) = (self.reports[i].1, self.reports[i].2);
            let velocity = (n > 1 || p.reports_without_speed == 0).then(|| v + self.error(p.speed_error_p95_mps));
            // Unconverged at first (out of range), the stated confidence after; the direction
            // of travel (polar velocity) once the measured speed is clear of zero.
            let speed_conf = if n > p.reports_without_speed { p.speed_confidence_mps } else { f64::INFINITY };
            let direction_conf = if velocity.is_some_and(|vm| vm.abs() > p.direction_min_speed_mps) {
                v2x::cpm::LANE_HEADING_CONFIDENCE_DEG
            } else {
                f64::NAN
            };
            // Track confirmation: without a direction, a young track near the pole is not sent yet.
            if direction_conf.is_nan() && from_pole <= p.confirm_within_m && t - born < p.confirm_track_s - 1e-9 {
                continue;
            }
            objects.push(SeenObject {
                object_id,
                x_m: x + ex - p.position_m,
                y_m: -6.0,
                position_confidence_m: conf,
                velocity_mps: velocity.map(|v| (v, 0.0)),
                velocity_confidence_mps: speed_conf,
                velocity_direction_confidence_deg: direction_conf,
                age_ms: 0,
                class: u.kind.class(),
                class_confidence_pct: 80,
            });
        }
        let c = pole_cpm(self.pole_src.station_id, self.pole_src.position, now_sys, &objects, &self.sensors);
        Ok(cpm::encode_cpm(&c, CpmEncoding::Conformant)?)
    }

    /// Notes that a measurement of the users in `ids`, taken at `measured_t`, reached the robot.
    pub(super) fn informed(&mut self, ids: impl Iterator<Item = u16>, measured_t: f64) {
        for id in ids {
            let i = id as usize - 1;
            if self.last_info[i].is_none_or(|l| measured_t > l) {
                self.last_info[i] = Some(measured_t);
            }
            if self.first_info[i].is_none_or(|f| measured_t < f) {
                self.first_info[i] = Some(measured_t);
            }
        }
    }
}

/// What the scenario's traffic does beyond the robot's envelope (named as `by_excursion`
/// reports them); the messages' excursions are added when the run has drawn them.
fn traffic_excursions(s: &Scenario, m: &ThreatModel) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    let mut add = |k: &str| {
        if !out.iter().any(|o| o == k) {
            out.push(k.to_string())
        }
    };
    for u in &s.users {
        let b = m.bounds(threat_class(u.kind));
        let cap = m.max_speed_mps.min(b.max_speed_mps);
        let mut top = u.speed_mps;
        if let Motion::Accelerate { accel_mps2, top_speed_mps, power_w_per_kg, .. } = u.motion {
            top = top.max(top_speed_mps.min(SCENE_HALF_LENGTH_M));
            if accel_mps2 > b.max_accel_mps2 + 1e-9 {
                add(&format!("{}_accel_beyond_bound", threat_class(u.kind).name()));
            }
            if power_w_per_kg.is_some_and(|p| p > b.max_specific_power_w_per_kg + 1e-9) {
                add(&format!("{}_power_beyond_bound", threat_class(u.kind).name()));
            }
            // The truth switches its acceleration on at once: an infinite jerk.
            add("acceleration_onset");
        }
        if u.speed_mps > cap + 1e-9 {
            add("speeder_beyond_cap");
        }
        let _ = top;
    }
    out
}

/// Runs one scenario; `log` receives the moderator's log lines when given.
pub fn run_scenario(
    s: &Scenario,
    cfg: &CampaignConfig,
    robot: &RobotConfig,
    mut log: Option<&mut Vec<moderator::log::LogLine>>,
) -> anyhow::Result<ScenarioResult> {
    let mut bot = VirtualRobot::new(robot, Framing::Uper)?;
    let mut w = World::new(s, cfg);
    let zod_half = cfg.scenario.zod_length_m / 2.0;
    let zod = ZoneOfDanger::around(0.0, cfg.scenario.zod_length_m);
    let d = cfg.scenario.duration_s;
    let manoeuvres = robot.manoeuvres().map_err(|e| anyhow!("campaign map: {e}"))?;
    let threat_model = robot.fusion_params().threat;
    let stale_s = robot.decision.stale_after_s;
    let max_age = robot.fusion.permanence_s;
    let cycle_s = robot.decision.cycle_ms as f64 / 1000.0;
    let horizon = robot.longest_horizon_s() + cfg.scenario.false_stop_margin_s;
    let intervals: Vec<Vec<[f64; 2]>> = s.users.iter().map(|u| zone_intervals(u, zod_half, d + horizon)).collect();
    let mut r = ScenarioResult {
        index: s.index,
        cpm_latency_s: s.cpm_latency_s,
        cpm_loss: s.cpm_loss,
        penetration: s.penetration,
        road_users: s.users.len(),
        excursions: traffic_excursions(s, &threat_model),
        ..Default::default()
    };
    let mut next_cpm = 0.0;
    let mut next_cam: Vec<f64> =
        s.users.iter().map(|u| u.appears_s + u.cam_phase_s / u.cam_hz.unwrap_or(1.0)).collect();
    let (mut next_cycle, mut next_merge) = (cycle_s, 0.0);
    let mut head: Option<usize> = None;
    let mut stop_since: Option<f64> = None;
    let mut stop_starts: Vec<[f64; 2]> = Vec::new();
    // The last request's true conflict area: what a STOP is judged against once it lapsed.
    let mut last_area = manoeuvres.area(None);
    let steps = (d / STEP_S).round() as u64;
    for step in 0..=steps {
        let t = step as f64 * STEP_S;
        let (_, now_sys) = bot.clock(t);
        for (i, u) in s.users.iter().enumerate() {
            if let Some(hz) = u.cam_hz {
                if t + 1e-9 >= next_cam[i] {
                    next_cam[i] += 1.0 / hz;
                    if !w.noise.chance(s.cam_loss) {
                        if let Some((bytes, src)) = w.cam_of(u, t, now_sys)? {
                            w.cam_queue.push_back((t + CAM_LATENCY_S, bytes, src));
                        }
                    }
                }
            }
        }
        let silent = s.pole_silent_at_s.is_some_and(|ts| t >= ts);
        if t + 1e-9 >= next_cpm {
            next_cpm += 1.0 / cfg.pole.cpm_hz;
            if !silent {
                let bytes = w.cpm_at(t, now_sys)?;
                if !w.noise.chance(s.cpm_loss) {
                    w.cpm_queue.push_back((t + s.cpm_latency_s, bytes));
                }
            }
        }
        while w.cam_queue.front().is_some_and(|(due, _, _)| *due <= t + 1e-9) {
            let (_, b, src) = w.cam_queue.pop_front().expect("checked");
            bot.deliver(t, MessageKind::Cam, &b, &src)?;
            w.informed(std::iter::once((src.station_id - 20_000) as u16), t - CAM_LATENCY_S);
        }
        while w.cpm_queue.front().is_some_and(|(due, _)| *due <= t + 1e-9) {
            let (_, b) = w.cpm_queue.pop_front().expect("checked");
            let ids: Vec<u16> =
                cpm::decode_cpm(&b).map(|c| c.objects.iter().map(|o| o.object_id % 1000).collect()).unwrap_or_default();
            let src = w.pole_src;
            bot.deliver(t, MessageKind::Cpm, &b, &src)?;
            w.informed(ids.into_iter(), t - s.cpm_latency_s);
        }
        // The age of the freshest measurement of each user within reach of the zone that has
        // reached the robot (what the robot must know about).
        for (i, u) in s.users.iter().enumerate() {
            if let Some((x, _)) = in_scene(u, t) {
                if x.abs() <= zod_half + 30.0 * robot.longest_horizon_s() {
                    let since = w.last_info[i].map_or(t - u.appears_s.max(0.0), |l| t - l);
                    w.max_gap_s[i] = w.max_gap_s[i].max(since);
                }
            }
        }
        let request = s.request_at(t);
        if let Some((i, _, kind)) = request {
            // A new road user at the head asks at once (its manoeuvre is news to the robot).
            if head != Some(i) || t + 1e-9 >= next_merge {
                head = Some(i);
                next_merge = t + 0.1;
                bot.merge_signal_for(t, kind.filter(|k| k.stated).map(|k| k.manoeuvre));
            }
        }
        if t + 1e-9 >= next_cycle {
            next_cycle += cycle_s;
            let c = bot.cycle(t);
            let stop = c.outcome.state == State::Danger;
            // The oracle is asked what the robot was: the same horizon (the stated manoeuvre,
            // or the most demanding, and where the robot stands) in the same directions.
            let oracle = c.line.horizon.map(|h| {
                let area = manoeuvres.area(h.manoeuvre);
                oracle_pass(s, &zod, &threat_model, &Request { horizon_s: h.total_s(), directions: area.directions }, t)
            });
            if let Some(l) = log.as_deref_mut() {
                l.push(c.line.clone());
            }
            bot.end_cycle();
            // Scored against what the road user truly does (its manoeuvre's area).
            let area = request.map(|(_, start, k)| (start, manoeuvres.area(k.map(|k| k.manoeuvre))));
            if let Some((_, a)) = area {
                last_area = a;
            }
            score_cycle(&mut r, s, &intervals, t, cycle_s, stop, oracle, cfg, area, &last_area);
            match (stop, stop_since) {
                (true, None) => stop_since = Some(t),
                (false, Some(a)) => {
                    stop_starts.push([a, t]);
                    stop_since = None;
                }
                _ => {}
            }
        }
    }
    if let Some(a) = stop_since {
        stop_starts.push([a, f64::INFINITY]);
    }
    r.warning_margins_s = warning_margins_s(s, &intervals, &stop_starts, d);
    beyond_reasons(&mut r, s, &w, &intervals, cfg, robot, stale_s, max_age);
    Ok(r)
}

/// How long before each true zone entry (while a merge is requested, within the run) the STOP
/// that covers it began.
pub(super) fn warning_margins_s(
    s: &Scenario,
    intervals: &[Vec<[f64; 2]>],
    stop_spans: &[[f64; 2]],
    duration_s: f64,
) -> Vec<f64> {
    intervals
        .iter()
        .flatten()
        .map(|iv| iv[0])
        .filter(|a| *a <= duration_s && s.merge_active(*a).is_some())
        .filter_map(|a| stop_spans.iter().find(|st| st[0] <= a && a <= st[1]).map(|st| a - st[0]))
        .collect()
}

/// One decision cycle scored. `request`: the merge request active now (its start and true
/// conflict area); `last_area`: the last request's (what a STOP after it is judged against).
#[allow(clippy::too_many_arguments)]
pub(super) fn score_cycle(
    r: &mut ScenarioResult,
    s: &Scenario,
    intervals: &[Vec<[f64; 2]>],
    t: f64,
    dt: f64,
    stop: bool,
    oracle_pass: Option<bool>,
    cfg: &CampaignConfig,
    request: Option<(f64, ConflictArea)>,
    last_area: &ConflictArea,
) {
    if stop {
        r.stop_s += dt;
        if !area_threat(s, intervals, last_area, t, cfg.scenario.false_stop_margin_s) {
            r.false_stop_s += dt;
        }
    }
    // A request counts from the robot's first decision cycle on it.
    let Some((start, area)) = request else { return };
    if t < start + dt - 1e-9 {
        return;
    }
    r.request_s += dt;
    r.request_cycles += 1;
    let danger = area_threat(s, intervals, &area, t, 0.0);
    if stop {
        r.stop_during_request_s += dt;
    } else if danger {
        r.unsafe_pass_s += dt;
        r.unsafe_cycles += 1;
    }
    if !danger {
        r.safe_request_s += dt;
        if !stop {
            r.pass_on_safe_request_s += dt;
        }
        if oracle_pass == Some(true) {
            r.oracle_pass_on_safe_request_s += dt;
        }
    }
}

#[allow(clippy::too_many_arguments)]
pub(super) fn beyond_reasons(
    r: &mut ScenarioResult,
    s: &Scenario,
    w: &World<'_>,
    intervals: &[Vec<[f64; 2]>],
    cfg: &CampaignConfig,
    robot: &RobotConfig,
    stale_s: f64,
    max_age_s: f64,
) {
    let tau_cross_s = robot.longest_horizon_s();
    if w.outliers > 0 {
        r.beyond.push(format!("{} CPM values outside their stated confidence", w.outliers));
        r.excursions.push("pole_outlier".into());
    }
    if w.cam_outliers > 0 {
        r.beyond.push(format!("{} CAM values outside their stated confidence", w.cam_outliers));
        r.excursions.push("cam_error_beyond_confidence".into());
    }
    if w.cam_tail > 0 {
        r.excursions.push("cam_heavy_tail".into());
    }
    // Traffic beyond the envelope is beyond what the robot states it holds, as a value beyond
    // its confidence is (the infinite jerk of the truth's acceleration onset excepted: the
    // default traffic has it, and the robot must hold it).
    for e in r.excursions.clone().iter().filter(|e| e.ends_with("_beyond_bound") || e.ends_with("_beyond_cap")) {
        r.beyond.push(format!("traffic beyond the robot's envelope: {e}"));
    }
    if s.cpm_latency_s > stale_s {
        r.beyond.push(format!("CPM latency {:.2} s beyond the stale limit {stale_s} s", s.cpm_latency_s));
    }
    if let Some(ts) = s.pole_silent_at_s {
        r.beyond.push(format!("pole silent from {ts:.1} s"));
    }
    for (i, u) in s.users.iter().enumerate() {
        if w.max_gap_s[i] > max_age_s {
            r.beyond.push(format!(
                "road user {}: freshest measurement {:.1} s old (object permanence {max_age_s} s)",
                u.id, w.max_gap_s[i]
            ));
        }
        let in_range =
            |t: f64| in_scene(u, t).is_some_and(|(x, _)| (x - cfg.pole.position_m).abs() <= cfg.pole.camera_range_m);
        for (_, iv) in s.occlusions.iter().filter(|(id, _)| *id == u.id) {
            let reported_before = w.first_info[i].is_some_and(|f| f < iv[0]);
            if in_range(iv[0]) && in_scene(u, iv[0] - 0.5).is_some() && reported_before {
                r.occlusion = true;
            } else if in_range(iv[0]) && !reported_before {
                // In view, but no report of it had reached the robot (camera misses, CPM
                // loss) when it was hidden: to the robot it appears only when the episode ends.
                r.beyond.push(format!(
                    "road user {} hidden from the pole from {:.1} s, before any report of it had reached the robot",
                    u.id, iv[0]
                ));
            } else if (0..=((iv[1] - iv[0]) / 0.1) as u32).any(|k| in_range(iv[0] + 0.1 * k as f64)) {
                // It came into range hidden: the pole first sees it when the episode ends.
                r.beyond.push(format!(
                    "road user {} hidden from the pole from {:.1} s, before it had been perceived",
                    u.id, iv[0]
                ));
            }
        }
        // Perceivable in time: connected, or inside the camera range the longest horizon before
        // entering plus the CPM latency (what the robot knows is that old: the warning the
        // camera's range physically allows is shorter by it).
        for iv in &intervals[i] {
            let t_seen = iv[0] - tau_cross_s - s.cpm_latency_s;
            let in_range = |t: f64| {
                in_scene(u, t).is_some_and(|(x, _)| (x - cfg.pole.position_m).abs() <= cfg.pole.camera_range_m)
            };
            if u.cam_hz.is_none() && t_seen >= u.appears_s && !in_range(t_seen) {
                r.beyond.push(format!("road user {} entered the zone at {:.1} s, out of every sensor's reach {:.1} s (+ the CPM latency) before", u.id, iv[0], tau_cross_s));
            }
        }
    }
}
