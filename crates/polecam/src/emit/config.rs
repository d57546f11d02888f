//! Emit's config sections — `[pole]`, `[cpm]`, `[obu]` — each with its checks, and what the
//! scheduler is configured with: the pole, the CPM rules and each camera's sensor geometry.

use super::*;
use crate::types::SeenSpan;

// ---- config: `[pole]`, `[cpm]`, `[obu]` ----

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoleConfig {
    pub lat_deg: f64,
    pub lon_deg: f64,
    #[serde(default)]
    pub altitude_m: Option<f64>,
    /// 95 % horizontal position confidence of the surveyed pole position.
    #[serde(default = "default_position_confidence_m")]
    pub position_confidence_m: f64,
    pub station_id: u32,
}
pub(super) fn default_position_confidence_m() -> f64 {
    0.5
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CpmConfig {
    pub rate_hz: f64,
    /// Objects whose last observation is older than this are left out of the CPM.
    pub max_object_age_ms: u64,
    /// A track not observed for longer than this before the CPM's reference time (missed
    /// detections, brief occlusion) is *coasted*: sent with its state predicted to the
    /// reference time and its confidences grown accordingly, until `max_object_age_ms`.
    pub coast_after_ms: u64,
    /// Frame-aligned generation: a CPM that is due (every 1/rate_hz on the clock) goes out as
    /// soon as the next frame's objects land, at most this long after it is due. 0 = on the
    /// clock alone. Capped at the period − 100 ms, so that two CPMs are never closer than the
    /// 100 ms of TS 103 324 V2.1.1 §6.1.2; the average rate stays rate_hz.
    pub align_window_ms: u64,
    /// Split a cycle's objects over several CPMs above this size (ITS-G5 MTU minus GN/BTP).
    pub max_message_bytes: usize,
    pub encoding: v2x::cpm::CpmEncoding,
    /// Only moving objects (|v| > threshold) and objects without a speed yet are sent when
    /// false; parked cars are kept out of the CPM.
    pub include_stationary: bool,
    /// Track confirmation: a new track goes into CPMs once the pole knows which way it moves
    /// (the polar velocity's direction) or its speed, or once it is this old. A track of one
    /// or two detections — mostly the tracker losing a car at the image's edge for a frame —
    /// is not sent: to the robot a report without a direction is a road user of unknown
    /// speed that may head for the zone. 0 = every track from its first detection.
    pub confirm_track_ms: u64,
    /// ... for tracks this close to their camera (m): where a car driving away enters the
    /// view at the image's near edge. A track born farther out is sent at once — it is most
    /// likely a car approaching from afar, and its first report is warning time.
    pub confirm_within_m: f64,
    /// `"all"` (every object in every CPM) or `"etsi"` (TS 103 324 §6.1.2.3's inclusion rules:
    /// new, moved 4 m, 0.5 m/s, 4°, 1 s; VRUs 500 ms). See bench/RESULTS.md for the choice.
    pub object_inclusion: super::inclusion::ObjectInclusion,
}
impl Default for CpmConfig {
    fn default() -> Self {
        Self {
            rate_hz: 5.0,
            max_object_age_ms: 500,
            coast_after_ms: 100,
            align_window_ms: 100,
            max_message_bytes: 1_100,
            encoding: Default::default(),
            include_stationary: true,
            confirm_track_ms: 500,
            confirm_within_m: 40.0,
            object_inclusion: Default::default(),
        }
    }
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObuConfig {
    /// `udp://HOST:PORT` of the OBU, or `eth://IFACE` for GN in raw Ethernet frames (needs
    /// `framing = "gn"` and CAP_NET_RAW); no CPMs are sent when absent.
    pub url: Option<String>,
    pub framing: v2x::framing::Framing,
    pub pcap: Option<String>,
}

impl PoleConfig {
    pub fn validate(&self, problems: &mut Problems) {
        problems.require(self.lat_deg.abs() <= 90.0, "pole.lat_deg", self.lat_deg, "must be within -90..90");
        problems.require(self.lon_deg.abs() <= 180.0, "pole.lon_deg", self.lon_deg, "must be within -180..180");
        problems.require(
            self.position_confidence_m >= 0.0,
            "pole.position_confidence_m",
            self.position_confidence_m,
            "must not be negative",
        );
    }

    /// The surveyed pole position as the CPM's reference position.
    pub fn position(&self) -> GeoPosition {
        GeoPosition {
            lat_deg: self.lat_deg,
            lon_deg: self.lon_deg,
            altitude_m: self.altitude_m,
            semi_major_m: self.position_confidence_m,
            semi_minor_m: self.position_confidence_m,
            semi_major_orientation_deg: 0.0,
        }
    }
}

impl CpmConfig {
    pub fn validate(&self, problems: &mut Problems) {
        // TS 103 324 V2.1.1 clause 6.1.2: the generation interval lies between 100 ms and 1 s.
        problems.require(
            (1.0..=10.0).contains(&self.rate_hz),
            "cpm.rate_hz",
            self.rate_hz,
            "must be within 1..10 Hz (TS 103 324 V2.1.1 §6.1.2: a CPM every 100 ms to 1 s)",
        );
        problems.require(
            self.align_window_ms <= 900,
            "cpm.align_window_ms",
            self.align_window_ms,
            "must be within 0..900 (it is capped at the period − 100 ms anyway)",
        );
        problems.require(
            self.max_message_bytes >= 200,
            "cpm.max_message_bytes",
            self.max_message_bytes,
            "must be at least 200",
        );
        problems.require(self.confirm_track_ms <= self.max_object_age_ms.max(1_000), "cpm.confirm_track_ms", self.confirm_track_ms, "must not exceed 1000 ms (or cpm.max_object_age_ms): a slow or far road user would be held back longer than the robot's stale limit");
    }
}

impl ObuConfig {
    pub fn validate(&self, problems: &mut Problems) {
        if let Some(url) = &self.url {
            match v2x::link::parse_obu_url(url) {
                Err(why) => problems.push("obu.url", quoted(url), why),
                Ok(u) => {
                    if let Err(why) = v2x::link::check_framing(&u, self.framing) {
                        problems.push("obu.framing", format!("{:?}", self.framing), why);
                    }
                }
            }
        }
    }
}

/// One camera as the CPM describes it.
#[derive(Debug, Clone)]
pub struct CameraGeometry {
    pub sensor_id: u8,
    pub heading_deg: f64,
    pub sensor: SensorDescription,
    /// The camera's calibration origin, East/North metres from the pole (0 when they coincide).
    pub origin_offset_m: (f64, f64),
    /// The ground points the sector was measured from ([`Self::with_footprint`]), each with
    /// its image column as a share of the frame's width: a partial cover narrows the sector to
    /// the points of the columns still seen ([`Self::narrowed`]). Empty for a nominal sector.
    pub footprint: std::sync::Arc<Vec<(f64, f64, f64)>>,
}

/// Margin added on each side of a sector measured from the ground footprint (degrees): the
/// lateral smoothing and coasting move an object a little off the pixel it was seen at.
pub const SECTOR_MARGIN_DEG: f64 = 1.0;

impl CameraGeometry {
    /// The perception region from where the camera's objects can actually lie: the smallest
    /// sector (seen from the pole, the CPM's reference position) that holds every ground
    /// point of `footprint` (East/North metres from the calibration origin, each within the
    /// reporting range), widened by [`SECTOR_MARGIN_DEG`]. Objects are placed with the ground
    /// model, so a sector from the same model holds them; one from the nominal field of view
    /// did not (21 of 1,180 demo objects lay up to 9° outside it). `None` when the footprint
    /// has fewer than two points (no ground in view): the caller keeps the nominal sector.
    /// Points without their image columns: the sector is kept, the footprint is not (a partial
    /// cover then narrows the sector by its share of the opening, [`Self::narrowed`]).
    pub fn with_footprint(self, footprint: &[(f64, f64)]) -> Option<Self> {
        self.sector_of(footprint.iter().copied())
    }

    /// [`Self::with_footprint`] from points that carry their image column (share of the
    /// frame's width, then East and North), kept for [`Self::narrowed`].
    pub fn with_column_footprint(mut self, footprint: Vec<(f64, f64, f64)>) -> Option<Self> {
        self = self.sector_of(footprint.iter().map(|&(_, e, n)| (e, n)))?;
        self.footprint = std::sync::Arc::new(footprint);
        Some(self)
    }

    /// This camera when it sees only `span` of its width (a partial cover): the sector of the
    /// footprint's points in those columns — exact for the ground model that places the
    /// objects — or, for a nominal sector, that share of its opening. `None` when nothing of
    /// the ground is left.
    pub fn narrowed(&self, span: SeenSpan) -> Option<Self> {
        if span.is_full() {
            return Some(self.clone());
        }
        if self.footprint.is_empty() {
            let s = &self.sensor;
            let width = (s.opening_end_deg - s.opening_start_deg).rem_euclid(360.0);
            let mut g = self.clone();
            // Counter-clockwise from the image's right edge (start) to its left edge (end).
            g.sensor.opening_start_deg = (s.opening_end_deg - span.to * width).rem_euclid(360.0);
            g.sensor.opening_end_deg = (s.opening_end_deg - span.from * width).rem_euclid(360.0);
            return Some(g);
        }
        self.clone().sector_of(
            self.footprint.iter().filter(|&&(u, _, _)| u >= span.from && u <= span.to).map(|&(_, e, n)| (e, n)),
        )
    }

    fn sector_of(mut self, footprint: impl Iterator<Item = (f64, f64)>) -> Option<Self> {
        let (oe, on) = self.origin_offset_m;
        let mut angles: Vec<f64> = footprint
            .map(|(e, n)| (n + on).atan2(e + oe).to_degrees().rem_euclid(360.0))
            .filter(|a| a.is_finite())
            .collect();
        if angles.len() < 2 {
            return None;
        }
        angles.sort_by(f64::total_cmp);
        // The sector is the circle minus its largest empty gap between neighbouring bearings.
        let (mut gap, mut after) = (angles[0] + 360.0 - angles[angles.len() - 1], 0);
        for i in 1..angles.len() {
            if angles[i] - angles[i - 1] > gap {
                (gap, after) = (angles[i] - angles[i - 1], i);
            }
        }
        let start = angles[after];
        let end = angles[(after + angles.len() - 1) % angles.len()];
        self.sensor.opening_start_deg = (start - SECTOR_MARGIN_DEG).rem_euclid(360.0);
        self.sensor.opening_end_deg = (end + SECTOR_MARGIN_DEG).rem_euclid(360.0);
        Some(self)
    }

    /// Whether a point (East/North metres from the pole) lies in this camera's declared
    /// perception region: within its range and its opening, counter-clockwise from start to end
    /// (TS 103 324 V2.1.1 §7.6.3, RadialShape).
    pub fn contains(&self, x_m: f64, y_m: f64) -> bool {
        let s = &self.sensor;
        let a = y_m.atan2(x_m).to_degrees().rem_euclid(360.0);
        x_m.hypot(y_m) <= s.range_m
            && (a - s.opening_start_deg).rem_euclid(360.0)
                <= (s.opening_end_deg - s.opening_start_deg).rem_euclid(360.0)
    }

    /// The camera's perception region: a sector around its road direction, as wide as the
    /// part of the horizontal field of view the ROI covers, as deep as the calibrated range.
    pub fn new(
        sensor_id: u8,
        heading_deg: f64,
        hfov_deg: f64,
        roi_x: u32,
        roi_w: u32,
        frame_w: u32,
        range_m: f64,
    ) -> Self {
        // Pixel column → bearing offset: linear in the column (adequate for the sector bounds).
        let left = (roi_x as f64 / frame_w as f64 - 0.5) * hfov_deg;
        let right = ((roi_x + roi_w) as f64 / frame_w as f64 - 0.5) * hfov_deg;
        // CartesianAngle is counter-clockwise from East: 90° − compass bearing.
        let to_cartesian = |bearing: f64| (90.0 - bearing).rem_euclid(360.0);
        Self {
            sensor_id,
            heading_deg,
            sensor: SensorDescription {
                sensor_id,
                sensor_type: cpm::SENSOR_TYPE_MONOVIDEO,
                range_m,
                // Counter-clockwise order: from the right edge of the image to the left edge.
                opening_start_deg: to_cartesian(heading_deg + right),
                opening_end_deg: to_cartesian(heading_deg + left),
                confidence_pct: 90,
            },
            origin_offset_m: (0.0, 0.0),
            footprint: Default::default(),
        }
    }
}

#[derive(Debug, Clone)]
pub struct EmitConfig {
    pub station_id: u32,
    pub pole: GeoPosition,
    pub cameras: Vec<CameraGeometry>,
    pub period: Duration,
    pub max_object_age: Duration,
    pub coast_after: Duration,
    pub align_window: Duration,
    pub max_message_bytes: usize,
    pub encoding: CpmEncoding,
    pub include_stationary: bool,
    pub confirm_track: Duration,
    pub confirm_within_m: f64,
    pub object_inclusion: super::inclusion::ObjectInclusion,
}

impl EmitConfig {
    /// The scheduler's view of `[pole]`, `[cpm]` and the cameras.
    pub fn new(station_id: u32, pole: &PoleConfig, cpm: &CpmConfig, cameras: Vec<CameraGeometry>) -> Self {
        if cpm.encoding == CpmEncoding::Asn1cCompat {
            tracing::warn!("cpm.encoding = \"asn1c-compat\": CPMs are written WITHOUT the container-count extension bit; they are not conformant to TS 103 324 and only asn1c-based receivers (Vanetza, ROS etsi_its_messages) read them");
        }
        Self {
            station_id,
            pole: pole.position(),
            cameras,
            period: Duration::from_secs_f64(1.0 / cpm.rate_hz),
            max_object_age: Duration::from_millis(cpm.max_object_age_ms),
            coast_after: Duration::from_millis(cpm.coast_after_ms),
            // ≤ period − 100 ms, so that two CPMs are never closer than T_GenCpmMin = 100 ms.
            align_window: Duration::from_millis(cpm.align_window_ms)
                .min(Duration::from_secs_f64(1.0 / cpm.rate_hz).saturating_sub(Duration::from_millis(100))),
            max_message_bytes: cpm.max_message_bytes,
            encoding: cpm.encoding,
            include_stationary: cpm.include_stationary,
            confirm_track: Duration::from_millis(cpm.confirm_track_ms),
            confirm_within_m: cpm.confirm_within_m,
            object_inclusion: cpm.object_inclusion,
        }
    }
}
