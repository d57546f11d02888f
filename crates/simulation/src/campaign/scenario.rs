//! One scenario: its road users (the one world model, [`crate::world`]) and how one is drawn
//! from a seed.

use super::*;

/// One randomized scenario, complete: a replayable file is this as JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scenario {
    pub index: u64,
    pub seed: u64,
    pub users: Vec<RoadUser>,
    /// Merge requests [start, end] (s).
    pub merges: Vec<[f64; 2]>,
    /// Per merge request: the manoeuvre the road user makes, and whether the request states it
    /// to the robot (else the robot takes the most demanding). Absent (older files): unstated,
    /// and scored as the most demanding.
    #[serde(default)]
    pub manoeuvres: Vec<MergeKind>,
    pub penetration: f64,
    pub cam_loss: f64,
    pub cpm_loss: f64,
    pub cpm_latency_s: f64,
    pub camera_miss: f64,
    pub pole_silent_at_s: Option<f64>,
    /// Per-report outlier draws use this seed; `outliers` says whether any happened.
    pub noise_seed: u64,
    /// Episodes in which the pole does not report a road user: (user id, [start, end] s).
    #[serde(default)]
    pub occlusions: Vec<(u16, [f64; 2])>,
    /// When the pole's tracker gives a road user a new object id: (user id, t s).
    #[serde(default)]
    pub id_switches: Vec<(u16, f64)>,
}

/// What one merge request is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MergeKind {
    pub manoeuvre: Manoeuvre,
    pub stated: bool,
}

impl Scenario {
    /// Scenario `index` of campaign seed `seed`.
    pub fn sample(cfg: &CampaignConfig, seed: u64, index: u64) -> Self {
        let mut r = Rng::new(seed ^ index.wrapping_mul(0xD6E8_FEB8_6659_FD93));
        let t = &cfg.traffic;
        let zod_half = cfg.scenario.zod_length_m / 2.0;
        let penetration = r.range(cfg.v2x.penetration);
        let cam_hz = r.range(cfg.v2x.cam_hz);
        let n = r.int(t.road_users);
        let mut users = Vec::new();
        for id in 1..=n as u16 {
            let w = t.kind_weights;
            let pick = r.unit() * w.iter().sum::<f64>();
            let kind = if pick < w[0] {
                Kind::Car
            } else if pick < w[0] + w[1] {
                Kind::Truck
            } else if pick < w[0] + w[1] + w[2] {
                Kind::Motorcycle
            } else {
                Kind::Cyclist
            };
            let speed = match kind {
                Kind::Cyclist => r.range(t.cyclist_speed_mps),
                Kind::Truck => r.range(t.truck_speed_mps),
                _ if r.chance(t.p_speeder) => r.range(t.speeder_speed_mps),
                _ => r.range(t.speed_mps),
            };
            let direction = if r.chance(0.5) { 1.0 } else { -1.0 };
            // Where and when it is seen to be: `distance` from the robot at `at_s`. It has been
            // driving since it entered the scene at its far end (possibly before t = 0), so no
            // road user appears out of nowhere next to the zone.
            let distance = r.range(t.start_distance_m);
            let at_s = r.range(t.start_time_s);
            let x0 = -direction * SCENE_HALF_LENGTH_M;
            let appears_s = at_s - (SCENE_HALF_LENGTH_M - distance) / speed;
            let motion = if r.chance(t.p_brake_to_stop_in_zone) {
                // Stops somewhere inside the zone: braking distance v²/2b before the stop.
                let decel = r.range([2.0, 6.0]);
                let stop_x = r.range([-zod_half, zod_half]);
                let brake_from = (stop_x - x0).abs() - speed * speed / (2.0 * decel);
                if brake_from > 0.0 {
                    Motion::BrakeToStop { brake_at_s: brake_from / speed, decel_mps2: decel }
                } else {
                    Motion::Cruise
                }
            } else if r.chance(t.p_accelerate) {
                // Cruises to `distance`, then accelerates (from the moment it is seen); a
                // cyclist within its own abilities.
                let (accel, top) = match kind {
                    Kind::Cyclist => (
                        r.range([t.accel_mps2[0].min(t.cyclist_accel_mps2), t.cyclist_accel_mps2]),
                        t.cyclist_speed_mps[1],
                    ),
                    Kind::Truck => (r.range(t.truck_accel_mps2), t.truck_speed_mps[1]),
                    Kind::Motorcycle => (r.range(t.motorcycle_accel_mps2), t.speed_mps[1]),
                    Kind::Car => (r.range(t.accel_mps2), t.speed_mps[1]),
                };
                // Cars and trucks: power-limited at speed (a = P/v above P/a).
                let power = match kind {
                    Kind::Car => Some(r.range(t.specific_power_w_per_kg)),
                    Kind::Truck => Some(r.range(t.truck_specific_power_w_per_kg)),
                    _ => None,
                };
                Motion::Accelerate {
                    accel_mps2: accel,
                    top_speed_mps: top.max(speed),
                    from_s: at_s - appears_s,
                    power_w_per_kg: power,
                }
            } else {
                Motion::Cruise
            };
            let connected = kind != Kind::Cyclist && r.chance(penetration);
            users.push(RoadUser {
                id,
                kind,
                direction,
                x0_m: x0,
                appears_s,
                speed_mps: speed,
                motion,
                cam_hz: connected.then_some(cam_hz),
                cam_phase_s: r.unit(),
            });
        }
        let mut merges = Vec::new();
        let d = cfg.scenario.duration_s;
        for _ in 0..r.int(cfg.merge.requests) {
            let len = r.range(cfg.merge.duration_s);
            let start = r.range([1.0, (d - len).max(1.0)]);
            merges.push([start, (start + len).min(d)]);
        }
        merges.sort_by(|a, b| a[0].total_cmp(&b[0]));
        let manoeuvres = merges
            .iter()
            .map(|_| {
                let w = cfg.merge.manoeuvre_weights;
                let mut pick = r.unit() * w.iter().sum::<f64>();
                let mut m = Manoeuvre::ALL[4];
                for (k, wk) in w.iter().enumerate() {
                    if pick < *wk {
                        m = Manoeuvre::ALL[k];
                        break;
                    }
                    pick -= wk;
                }
                MergeKind { manoeuvre: m, stated: r.chance(cfg.merge.p_stated) }
            })
            .collect();
        let mut occlusions = Vec::new();
        let mut id_switches = Vec::new();
        for u in &users {
            if r.chance(cfg.pole.p_occlusion) {
                let len = r.range(cfg.pole.occlusion_s);
                let start = r.range([0.0, (d - len).max(0.0)]);
                occlusions.push((u.id, [start, start + len]));
            }
            if r.chance(cfg.pole.p_id_switch) {
                id_switches.push((u.id, r.range([0.0, d])));
            }
        }
        Self {
            occlusions,
            id_switches,
            index,
            seed,
            users,
            merges,
            manoeuvres,
            penetration,
            cam_loss: r.range(cfg.v2x.loss),
            cpm_loss: r.range(cfg.pole.loss),
            cpm_latency_s: r.range(cfg.pole.latency_s),
            camera_miss: r.range(cfg.pole.miss),
            pole_silent_at_s: r.chance(cfg.pole.p_silent).then(|| r.range([d * 0.25, d * 0.75])),
            noise_seed: r.next_u64(),
        }
    }

    /// Whether the pole cannot see road user `id` at `t` (an occlusion episode).
    pub(super) fn occluded(&self, id: u16, t: f64) -> bool {
        self.occlusions.iter().any(|(u, iv)| *u == id && iv[0] <= t && t < iv[1])
    }

    /// The CPM object id the pole gives road user `id` at `t`.
    pub(super) fn object_id(&self, id: u16, t: f64) -> u16 {
        if self.id_switches.iter().any(|(u, ts)| *u == id && t >= *ts) {
            id + 1000
        } else {
            id
        }
    }

    pub(super) fn merge_active(&self, t: f64) -> Option<f64> {
        self.merges.iter().find(|m| m[0] <= t && t <= m[1]).map(|m| m[0])
    }

    /// The merge request at the head of the side road at `t` (the first active one: the robot
    /// is asked about one road user at a time): its index, when it became the head (its start,
    /// or the end of the request before it that overlapped it), and what it is (None for an
    /// older file's request: unstated, scored as the most demanding).
    pub(super) fn request_at(&self, t: f64) -> Option<(usize, f64, Option<MergeKind>)> {
        let i = self.merges.iter().position(|m| m[0] <= t && t <= m[1])?;
        let start = self.merges[..i]
            .iter()
            .filter(|m| m[0] <= self.merges[i][1] && m[1] >= self.merges[i][0])
            .map(|m| m[1])
            .fold(self.merges[i][0], f64::max);
        Some((i, start, self.manoeuvres.get(i).copied()))
    }
}
