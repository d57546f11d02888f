//! The campaign's scenario distribution (`configs/campaign.toml`) and the robot it runs.

use super::*;

// ---------------------------------------------------------------- config

/// `configs/campaign.toml`: the scenario distribution. Ranges are `[min, max]`, sampled
/// uniformly.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct CampaignConfig {
    pub scenario: ScenarioSection,
    pub traffic: TrafficSection,
    pub v2x: V2xSection,
    pub pole: PoleSection,
    pub merge: MergeSection,
    /// Overrides of the robot config's `[decision]` and `[fusion]` keys, TOML as in robot.toml.
    pub moderator: ModeratorSection,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScenarioSection {
    pub duration_s: f64,
    /// STOP counts as false when no true road user in the request's directions enters within
    /// its manoeuvre's clearing time + this. (Unsafe PASS: one enters within the clearing
    /// time; the clearing times are the robot's `[manoeuvre]` table, the one definition.)
    pub false_stop_margin_s: f64,
    pub zod_length_m: f64,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrafficSection {
    /// The site's posted speed limit: the robot's `fusion.speed_limit_kmh` (its worst case's
    /// cap is this × `fusion.speed_limit_factor`), unless `[moderator.fusion]` says otherwise.
    pub speed_limit_kmh: f64,
    pub road_users: [u32; 2],
    pub speed_mps: [f64; 2],
    pub cyclist_speed_mps: [f64; 2],
    /// Relative frequencies of car, truck, motorcycle, cyclist.
    pub kind_weights: [f64; 4],
    /// Where users are when they appear: distance from the robot along the road, and when.
    pub start_distance_m: [f64; 2],
    pub start_time_s: [f64; 2],
    pub p_brake_to_stop_in_zone: f64,
    pub p_accelerate: f64,
    pub accel_mps2: [f64; 2],
    /// An accelerating car's or truck's power per mass (W/kg): above P/a it speeds up at P/v
    /// (motorcycles and cyclists have no power limit here). Its top is the robot's default
    /// `fusion.max_specific_power_w_per_kg`.
    pub specific_power_w_per_kg: [f64; 2],
    /// The most a cyclist accelerates.
    pub cyclist_accel_mps2: f64,
    /// Trucks and buses drive and accelerate as heavy vehicles do: their own speed range (the
    /// EU speed limiter's 90 km/h = 25 m/s at the top), acceleration and power per mass.
    pub truck_speed_mps: [f64; 2],
    pub truck_accel_mps2: [f64; 2],
    pub truck_specific_power_w_per_kg: [f64; 2],
    /// A motorcycle's acceleration when it accelerates (no power limit).
    pub motorcycle_accel_mps2: [f64; 2],
    /// The chance that a car or motorcycle is a speeder, cruising at a speed from
    /// `speeder_speed_mps` instead (the beyond-envelope campaign: up to 1.7 × the limit).
    pub p_speeder: f64,
    pub speeder_speed_mps: [f64; 2],
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct V2xSection {
    /// Share of connected road users (per scenario, sampled from this range).
    pub penetration: [f64; 2],
    pub cam_hz: [f64; 2],
    pub loss: [f64; 2],
    /// The stated 95 % confidences of a CAM's position and speed. The true error is Gaussian
    /// with σ = confidence / 1.96 (so 5 % of the values lie outside what the car states: such
    /// a scenario is beyond its stated confidence), and `error_tail_rate` of them come from a
    /// 3× wider Gaussian (a heavy tail).
    pub position_confidence_m: f64,
    pub speed_confidence_mps: f64,
    pub error_tail_rate: f64,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct PoleSection {
    /// Along-road position of the pole relative to the robot (m); it stands 6 m beyond the road.
    pub position_m: f64,
    pub camera_range_m: f64,
    pub cpm_hz: f64,
    pub latency_s: [f64; 2],
    pub loss: [f64; 2],
    /// Probability that a CPM leaves out an object in range (camera miss).
    pub miss: [f64; 2],
    /// Stated 95 % position confidence: this share of the distance from the pole, at least
    /// `min_position_confidence_m` (a monocular camera's error grows with range).
    pub position_confidence_pct: f64,
    pub min_position_confidence_m: f64,
    /// Stated 95 % speed confidence (m/s); above 1.25 m/s the CDD sends it as "out of range".
    pub speed_confidence_mps: f64,
    /// The *true* error, as the accuracy bench measured it (bench/RESULTS.md, default variant,
    /// all scenes): Gaussian with a 95 % half-width of this share of the range, at least
    /// `error_min_p95_m` (distance p95 1.225 m within 40 m, 3.58 % at 40–80 m), and a speed
    /// error whose p95 is `speed_error_p95_mps` (5.75 km/h = 1.6 m/s).
    pub error_p95_pct: f64,
    pub error_min_p95_m: f64,
    pub speed_error_p95_mps: f64,
    /// Heavy tails: per value, the chance of an error drawn 3× wider than the measured one
    /// (such a scenario is "beyond confidence").
    pub outlier_rate: f64,
    /// Occlusion: per road user, the chance of one episode in which the pole does not report
    /// it (hidden behind a larger vehicle), lasting `occlusion_s` (uniform).
    pub p_occlusion: f64,
    pub occlusion_s: [f64; 2],
    /// Per road user, the chance that the pole's tracker gives it a new object id once.
    pub p_id_switch: f64,
    /// A new track's (a new object id's) first reports carry no bounded speed: the first has
    /// no velocity at all (one position), the others until this many the pole's unconverged
    /// speed with its confidence out of range, as the real pole sends them.
    pub reports_without_speed: u32,
    /// From its second report on, a track's velocity carries the direction of travel (polar
    /// velocity, 5° confidence) once its measured speed is above this (m/s): the real pole
    /// states it when its speed lies 1.96 σ from zero.
    pub direction_min_speed_mps: f64,
    /// Track confirmation, as the real pole's `cpm.confirm_track_ms`: a new track's reports
    /// without a direction are not sent until it is this old (s).
    pub confirm_track_s: f64,
    /// ... for tracks this close to the pole (m), as `cpm.confirm_within_m`.
    pub confirm_within_m: f64,
    /// Probability that the pole goes silent mid-run.
    pub p_silent: f64,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct MergeSection {
    pub requests: [u32; 2],
    pub duration_s: [f64; 2],
    /// Relative frequencies of the manoeuvres: right turn, left turn, crossing, pedestrian
    /// crossing, cyclist crossing.
    pub manoeuvre_weights: [f64; 5],
    /// The chance that a request states its manoeuvre (else the robot takes the most
    /// demanding one: the gate camera cannot see a driver's indicator).
    pub p_stated: f64,
}

#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModeratorSection {
    pub decision: Option<toml::Table>,
    pub fusion: Option<toml::Table>,
    pub manoeuvre: Option<toml::Table>,
    pub envelope: Option<toml::Table>,
}

impl Default for CampaignConfig {
    fn default() -> Self {
        Self {
            scenario: ScenarioSection { duration_s: 20.0, false_stop_margin_s: 2.0, zod_length_m: 50.0 },
            traffic: TrafficSection {
                speed_limit_kmh: 80.0,
                road_users: [1, 6],
                speed_mps: [2.0, 30.0],
                cyclist_speed_mps: [2.0, 8.0],
                kind_weights: [0.6, 0.15, 0.1, 0.15],
                start_distance_m: [60.0, 260.0],
                start_time_s: [0.0, 10.0],
                p_brake_to_stop_in_zone: 0.15,
                p_accelerate: 0.2,
                accel_mps2: [0.5, 3.0],
                specific_power_w_per_kg: [15.0, 40.0],
                cyclist_accel_mps2: 1.0,
                truck_speed_mps: [2.0, 25.0],
                truck_accel_mps2: [0.3, 1.2],
                truck_specific_power_w_per_kg: [5.0, 15.0],
                motorcycle_accel_mps2: [0.5, 3.0],
                p_speeder: 0.0,
                speeder_speed_mps: [30.0, 37.8],
            },
            v2x: V2xSection {
                penetration: [0.0, 1.0],
                cam_hz: [1.0, 10.0],
                loss: [0.0, 0.5],
                position_confidence_m: 1.0,
                speed_confidence_mps: 0.2,
                error_tail_rate: 0.0,
            },
            pole: PoleSection {
                position_m: -20.0,
                camera_range_m: 220.0,
                cpm_hz: 5.0,
                latency_s: [0.1, 0.5],
                loss: [0.0, 0.5],
                miss: [0.0, 0.3],
                position_confidence_pct: 5.0,
                min_position_confidence_m: 1.5,
                speed_confidence_mps: 1.5,
                error_p95_pct: 3.58,
                error_min_p95_m: 1.225,
                speed_error_p95_mps: 1.6,
                outlier_rate: 0.001,
                p_occlusion: 0.3,
                occlusion_s: [0.2, 5.0],
                p_id_switch: 0.2,
                reports_without_speed: 2,
                direction_min_speed_mps: 3.0,
                confirm_track_s: 0.5,
                confirm_within_m: 40.0,
                p_silent: 0.1,
            },
            merge: MergeSection {
                requests: [1, 3],
                duration_s: [2.0, 8.0],
                manoeuvre_weights: [0.45, 0.45, 0.0, 0.05, 0.05],
                p_stated: 0.8,
            },
            moderator: ModeratorSection::default(),
        }
    }
}

impl Default for ScenarioSection {
    fn default() -> Self {
        CampaignConfig::default().scenario
    }
}
impl Default for TrafficSection {
    fn default() -> Self {
        CampaignConfig::default().traffic
    }
}
impl Default for V2xSection {
    fn default() -> Self {
        CampaignConfig::default().v2x
    }
}
impl Default for PoleSection {
    fn default() -> Self {
        CampaignConfig::default().pole
    }
}
impl Default for MergeSection {
    fn default() -> Self {
        CampaignConfig::default().merge
    }
}

impl CampaignConfig {
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("campaign config {}", path.display()))?;
        let c: Self = toml::from_str(&text).map_err(|e| anyhow!("campaign config {}: {e}", path.display()))?;
        c.validate().map_err(|e| anyhow!("campaign config {}: {e}", path.display()))?;
        Ok(c)
    }

    pub(super) fn validate(&self) -> Result<(), String> {
        let range = |k: &str, r: [f64; 2], lo: f64, hi: f64| {
            if r[0].is_finite() && r[1].is_finite() && lo <= r[0] && r[0] <= r[1] && r[1] <= hi {
                Ok(())
            } else {
                Err(format!("key `{k}` = {r:?}: needs {lo} <= min <= max <= {hi}"))
            }
        };
        let t = &self.traffic;
        range("traffic.speed_mps", t.speed_mps, 0.5, 70.0)?;
        range("traffic.speed_limit_kmh", [t.speed_limit_kmh; 2], 5.0, 250.0)?;
        range("traffic.cyclist_speed_mps", t.cyclist_speed_mps, 0.5, 70.0)?;
        range("traffic.start_distance_m", t.start_distance_m, 26.0, SCENE_HALF_LENGTH_M)?;
        range("traffic.start_time_s", t.start_time_s, 0.0, self.scenario.duration_s)?;
        range("traffic.accel_mps2", t.accel_mps2, 0.0, 10.0)?;
        range("traffic.specific_power_w_per_kg", t.specific_power_w_per_kg, 1.0, 1000.0)?;
        range("traffic.truck_speed_mps", t.truck_speed_mps, 0.5, 70.0)?;
        range("traffic.truck_accel_mps2", t.truck_accel_mps2, 0.0, 10.0)?;
        range("traffic.truck_specific_power_w_per_kg", t.truck_specific_power_w_per_kg, 1.0, 1000.0)?;
        range("traffic.motorcycle_accel_mps2", t.motorcycle_accel_mps2, 0.0, 15.0)?;
        range("traffic.speeder_speed_mps", t.speeder_speed_mps, 0.5, 100.0)?;
        range("traffic.p_speeder", [t.p_speeder; 2], 0.0, 1.0)?;
        range("v2x.error_tail_rate", [self.v2x.error_tail_rate; 2], 0.0, 1.0)?;
        range("merge.p_stated", [self.merge.p_stated; 2], 0.0, 1.0)?;
        if self.merge.manoeuvre_weights.iter().any(|w| !(*w >= 0.0))
            || self.merge.manoeuvre_weights.iter().sum::<f64>() <= 0.0
        {
            return Err(format!(
                "key `merge.manoeuvre_weights` = {:?}: needs non-negative weights, not all 0",
                self.merge.manoeuvre_weights
            ));
        }
        range("v2x.penetration", self.v2x.penetration, 0.0, 1.0)?;
        range("v2x.cam_hz", self.v2x.cam_hz, 0.1, 10.0)?;
        range("v2x.loss", self.v2x.loss, 0.0, 0.99)?;
        range("pole.latency_s", self.pole.latency_s, 0.0, 10.0)?;
        range("pole.loss", self.pole.loss, 0.0, 0.99)?;
        range("pole.miss", self.pole.miss, 0.0, 0.99)?;
        range("pole.occlusion_s", self.pole.occlusion_s, 0.0, self.scenario.duration_s)?;
        range("pole.direction_min_speed_mps", [self.pole.direction_min_speed_mps; 2], 0.0, 70.0)?;
        range("pole.confirm_track_s", [self.pole.confirm_track_s; 2], 0.0, 5.0)?;
        range("pole.confirm_within_m", [self.pole.confirm_within_m; 2], 0.0, 1000.0)?;
        for (k, p) in [
            ("pole.p_occlusion", self.pole.p_occlusion),
            ("pole.p_id_switch", self.pole.p_id_switch),
            ("pole.outlier_rate", self.pole.outlier_rate),
        ] {
            range(k, [p; 2], 0.0, 1.0)?;
        }
        if !(t.road_users[0] >= 1 && t.road_users[0] <= t.road_users[1] && t.road_users[1] <= 20) {
            return Err(format!("key `traffic.road_users` = {:?}: needs 1 <= min <= max <= 20", t.road_users));
        }
        if !(self.merge.requests[0] <= self.merge.requests[1] && self.merge.requests[1] <= 10) {
            return Err(format!("key `merge.requests` = {:?}: needs min <= max <= 10", self.merge.requests));
        }
        range("merge.duration_s", self.merge.duration_s, 0.1, self.scenario.duration_s)?;
        if !(self.scenario.duration_s > 1.0 && self.pole.cpm_hz > 0.0 && self.pole.cpm_hz <= 10.0) {
            return Err("keys `scenario.duration_s` > 1, `pole.cpm_hz` in (0, 10] needed".into());
        }
        if t.kind_weights.iter().any(|w| !(*w >= 0.0)) || t.kind_weights.iter().sum::<f64>() <= 0.0 {
            return Err(format!(
                "key `traffic.kind_weights` = {:?}: needs non-negative weights, not all 0",
                t.kind_weights
            ));
        }
        Ok(())
    }

    /// The robot's config: the campaign's map plus the `[moderator]` overrides.
    pub fn robot_config(&self) -> anyhow::Result<RobotConfig> {
        let frame = LocalFrame::new(ORIGIN.0, ORIGIN.1);
        let (w, e) = (
            frame.to_wgs84(-SCENE_HALF_LENGTH_M - 100.0, ROAD_NORTH_M),
            frame.to_wgs84(SCENE_HALF_LENGTH_M + 100.0, ROAD_NORTH_M),
        );
        let mut text = format!(
            "station_id = 4242\n[obu]\nlisten = \"udp://127.0.0.1:9\"\nsend = \"udp://127.0.0.1:9\"\n[map]\nrobot = [{}, {}]\nroad = [[{:.9}, {:.9}], [{:.9}, {:.9}]]\nzod_length_m = {}\n[cam]\nenabled = false\n[repeater]\nenabled = false\n",
            ORIGIN.0, ORIGIN.1, w.0, w.1, e.0, e.1, self.scenario.zod_length_m
        );
        let mut fusion = toml::Table::new();
        fusion.insert("speed_limit_kmh".into(), self.traffic.speed_limit_kmh.into());
        fusion.extend(self.moderator.fusion.clone().unwrap_or_default());
        for (name, table) in [
            ("decision", self.moderator.decision.as_ref()),
            ("fusion", Some(&fusion)),
            ("manoeuvre", self.moderator.manoeuvre.as_ref()),
        ] {
            if let Some(t) = table {
                text.push_str(&format!("[{name}]\n{}\n", toml::to_string(t)?));
            }
        }
        if let Some(e) = &self.moderator.envelope {
            // [envelope.<class>] tables: TOML writes the nested ones itself.
            let mut outer = toml::Table::new();
            outer.insert("envelope".into(), toml::Value::Table(e.clone()));
            text.push_str(&format!("{}\n", toml::to_string(&outer)?));
        }
        Ok(RobotConfig::from_toml(&text, Path::new("campaign [moderator]"))?)
    }
}
