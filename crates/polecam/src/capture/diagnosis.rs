//! A camera that cannot see, noticed from its own frames (issue 43): a stream frozen on one
//! frame (a USB hub that re-delivers its last buffer), a lens covered or a night too dark for
//! the detector, and a camera blinded by the sun. "No objects" from such a camera is not an
//! empty road: the pipeline withdraws the camera's sensor region from the CPM while a fault
//! stands (TS 103 324 §6.1.3.4: a sensor information container states what the sensor
//! perceives), and health, `/metrics`, the live view and the log name it.
//!
//! Cost: one pass over a sparse grid of the frame (at most [`GRID`] pixels, luma only), the
//! previous grid kept in a buffer allocated once; and every [`ALIGN_EVERY_US`] of stream time
//! one phase correlation of a 320-pixel-wide grey copy against the reference ([`Alignment`]).
//!
//! *Moved*: the frame against a reference frame of the same camera, by phase correlation (the
//! translation that best maps one onto the other; the static background dominates it, moving
//! traffic does not), converted to degrees with the camera's field of view. A turn beyond
//! [`MOVED_TOLERANCE_DEG`] makes every position of that camera wrong by metres at range (1° at
//! 6.5 m up moves a point at 80 m to 66 or 102 m), so its region is withdrawn; wind sway within
//! the tolerance is no fault. The correlation runs on the gradient magnitude (edges carry the
//! alignment; a change of light does not), and only a turn measured consistently for
//! [`MOVED_RAISE_AFTER_US`] counts: a bus filling the view makes the measure jump by degrees
//! from one comparison to the next. The reference is the first good frame of the run (none is
//! stored with the calibration yet: a camera turned while the pole was off is not noticed).
//!
//! Thresholds, and why:
//! - *frozen*: every sampled pixel identical to the previous frame's (in an image that is
//!   neither dark nor saturated, which repeat themselves when clipped). A live sensor's noise
//!   makes that impossible, and no two consecutive frames of the shared footage are identical
//!   (`ffmpeg -f framemd5` over all 2,675 frames; the smallest mean difference of the grid
//!   between consecutive frames is 0.04 grey levels, on roadside-along-road-2: a threshold
//!   above zero would raise on real footage);
//! - *dark or covered*: mean luma under 16 (of 255) with a spread under 8 — a cap, a hand, a
//!   black frame; a dim but structured night scene keeps its spread;
//! - *blinded*: over 60 % of the samples saturated (≥ 250): the sun in the lens or a white-out.
//!
//! - *blurred* and *partly covered* are judged in [`CELL_COLUMNS`] × [`CELL_ROWS`] cells of the
//!   same grid, each against its own running reference (an average over the last minute of
//!   stream time of that cell's good frames; the first second of the run builds it): the
//!   *sharpness* of a cell is its mean absolute luma difference between the neighbours of each
//!   grid point (a one-pixel central difference, which a defocus or a film of water removes
//!   first), its *contrast* the spread of its grid points. Blurred: the median of the cells'
//!   sharpness ratios under [`BLUR_RATIO`] for [`BLUR_RAISE_AFTER_US`] (unaltered shared
//!   footage stays ≥ 0.92 over any second; a Gaussian blur of σ = 1.5 px at 640 wide brings it
//!   to 0.40–0.51). A cell is covered when its contrast is under [`COVER_CONTRAST_RATIO`] of
//!   its reference and under [`COVER_CONTRAST_ABS`] grey levels (a cap or tape close to the
//!   lens is flat but for the sensor's noise: 0.02–0.14 of the reference; a sky cell is flat
//!   by nature and its reference says so); a column with [`COVER_CELLS_PER_COLUMN`] covered
//!   cells for [`COVER_RAISE_AFTER_US`] is lost. The camera then claims only the widest run of
//!   columns it still sees, less half a column at each covered side ([`SeenSpan`]); with no
//!   column left it is covered. Blur is judged only on the cells not covered, so a half cover
//!   is not a blur.
//!
//! A condition raises its fault once it has held for [`RAISE_AFTER_US`] of the stream's own
//! time (0.3 s: within the 0.5 s in which a car at 20 m/s moves 10 m; blur and partial cover
//! take longer, see above), and the fault clears once the frames have been good for as long.

use crate::types::{CaptureTime, SeenSpan};

/// The most pixels sampled per frame.
pub const GRID: usize = 80 * 45;
/// How long (stream time) a condition must hold before it is a fault, and a fault must be gone
/// before it clears.
pub const RAISE_AFTER_US: i64 = 300_000;
const DARK_MEAN: f64 = 16.0;
const DARK_SPREAD: f64 = 8.0;
const SATURATED: u8 = 250;
const BLINDED_SHARE: f64 = 0.6;

/// The cells blur and partial cover are judged in.
pub const CELL_COLUMNS: usize = 8;
pub const CELL_ROWS: usize = 5;
const CELLS: usize = CELL_COLUMNS * CELL_ROWS;
/// Blurred below this median ratio of the cells' sharpness to their references.
pub const BLUR_RATIO: f64 = 0.6;
/// How long a blur must hold before it is a fault (and be gone before it clears).
pub const BLUR_RAISE_AFTER_US: i64 = 1_000_000;
/// A cell is covered under this share of its reference contrast …
pub const COVER_CONTRAST_RATIO: f64 = 0.35;
/// … and under this spread (grey levels) of its grid points.
pub const COVER_CONTRAST_ABS: f64 = 3.0;
/// A column is covered with this many of its [`CELL_ROWS`] cells covered.
pub const COVER_CELLS_PER_COLUMN: usize = 2;
/// How long a column must be covered before it is lost, and seen again before it is back.
pub const COVER_RAISE_AFTER_US: i64 = 1_500_000;
pub const COVER_CLEAR_AFTER_US: i64 = 1_000_000;
/// The cells' references average over about this much stream time.
const REFERENCE_TAU_US: f64 = 60e6;
/// The first good frames of this much stream time build the references; nothing is judged on
/// the cells before.
const REFERENCE_WARM_UP_US: i64 = 1_000_000;

/// How often (stream time) the frame is compared with the reference.
pub const ALIGN_EVERY_US: i64 = 250_000;
/// A turn of the camera beyond this (pan or tilt) is a fault.
pub const MOVED_TOLERANCE_DEG: f64 = 0.5;
/// How long a turn must be seen before it is a fault, and gone before it clears.
pub const MOVED_RAISE_AFTER_US: i64 = 1_000_000;
/// The measures of one turn agree within this (a vehicle passing does not).
const MOVED_CONSISTENT_DEG: f64 = 0.5;
/// Below this peak of the phase correlation the comparison says nothing (a scene too changed
/// to compare: it neither raises nor clears).
const MIN_RESPONSE: f64 = 0.05;
const ALIGN_WIDTH: i32 = 320;

/// What is wrong with a camera's image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageFault {
    Frozen,
    DarkOrCovered,
    Blinded,
    Blurred,
    Moved,
    /// Part of the view covered: the camera still sees, and claims, the rest.
    PartlyCovered,
}

impl ImageFault {
    pub const ALL: [ImageFault; 6] =
        [Self::Frozen, Self::DarkOrCovered, Self::Blinded, Self::Blurred, Self::Moved, Self::PartlyCovered];

    pub fn name(self) -> &'static str {
        match self {
            Self::Frozen => "frozen",
            Self::DarkOrCovered => "dark or covered",
            Self::Blinded => "blinded",
            Self::Blurred => "blurred",
            Self::Moved => "moved",
            Self::PartlyCovered => "partly covered",
        }
    }

    /// Whether the camera sees nothing of its region with this fault (all but a partial cover).
    pub fn blinds(self) -> bool {
        self != Self::PartlyCovered
    }

    /// How long its condition must hold before it is raised, and be gone before it clears.
    fn hold_us(self) -> i64 {
        match self {
            Self::Blurred => BLUR_RAISE_AFTER_US,
            _ => RAISE_AFTER_US,
        }
    }
}

/// The camera's turn against its reference frame, by phase correlation.
#[derive(Debug)]
pub struct Alignment {
    hfov_deg: f64,
    reference: opencv::core::Mat,
    window: opencv::core::Mat,
    grey: opencv::core::Mat,
    small: opencv::core::Mat,
    gx: opencv::core::Mat,
    gy: opencv::core::Mat,
    current: opencv::core::Mat,
    next_check_us: Option<i64>,
    /// Moved (or aligned, while moved) since (stream µs), and the turn then: a real turn stays
    /// where it is, while a vehicle filling the view makes the correlation jump about.
    since: Option<(i64, f64, f64)>,
    moved: bool,
    /// The latest measure: (pan, tilt) in degrees and the correlation's peak.
    pub last: Option<(f64, f64, f64)>,
}

impl Alignment {
    pub fn new(hfov_deg: f64) -> Self {
        use opencv::core::Mat;
        Self {
            hfov_deg,
            reference: Mat::default(),
            window: Mat::default(),
            grey: Mat::default(),
            small: Mat::default(),
            gx: Mat::default(),
            gy: Mat::default(),
            current: Mat::default(),
            next_check_us: None,
            since: None,
            moved: false,
            last: None,
        }
    }

    pub fn moved(&self) -> bool {
        self.moved
    }

    /// Compares a BGR frame with the reference every [`ALIGN_EVERY_US`]; the first frame given
    /// (one that can see) becomes the reference. Returns whether the camera counts as moved.
    pub fn observe(&mut self, image: &opencv::core::Mat, captured: CaptureTime) -> opencv::Result<bool> {
        use opencv::core::{Mat, Size, CV_64F};
        use opencv::imgproc;
        use opencv::prelude::*;
        let t = captured.stream_us;
        if self.next_check_us.is_some_and(|n| t < n) {
            return Ok(self.moved);
        }
        self.next_check_us = Some(t + ALIGN_EVERY_US);
        let (w, h) = (image.cols(), image.rows());
        if w <= 0 || h <= 0 {
            return Ok(self.moved);
        }
        let small_h = ((ALIGN_WIDTH as f64 * h as f64 / w as f64).round() as i32).max(2);
        imgproc::cvt_color_def(image, &mut self.grey, imgproc::COLOR_BGR2GRAY)?;
        imgproc::resize(&self.grey, &mut self.small, Size::new(ALIGN_WIDTH, small_h), 0.0, 0.0, imgproc::INTER_AREA)?;
        // The gradient's magnitude, not the grey values: edges (kerbs, markings, buildings)
        // carry the alignment, and a change of light does not.
        imgproc::sobel_def(&self.small, &mut self.gx, CV_64F, 1, 0)?;
        imgproc::sobel_def(&self.small, &mut self.gy, CV_64F, 0, 1)?;
        opencv::core::magnitude(&self.gx, &self.gy, &mut self.current)?;
        if self.reference.empty() {
            self.current.copy_to(&mut self.reference)?;
            imgproc::create_hanning_window(&mut self.window, Size::new(ALIGN_WIDTH, small_h), CV_64F)?;
            return Ok(false);
        }
        if self.small.size()? != self.reference.size()? {
            // Another resolution than the reference's: not comparable; a new reference.
            self.reference = Mat::default();
            return Ok(self.moved);
        }
        let mut response = 0.0;
        let shift = imgproc::phase_correlate(&self.reference, &self.current, &self.window, Some(&mut response))?;
        // Pixels of the small copy → degrees: the horizontal field of view over its width, the
        // vertical one (from the horizontal and the aspect) over its height.
        let px_deg = self.hfov_deg / ALIGN_WIDTH as f64;
        let vfov_deg =
            2.0 * ((self.hfov_deg.to_radians() / 2.0).tan() * small_h as f64 / ALIGN_WIDTH as f64).atan().to_degrees();
        let (pan, tilt) = (shift.x * px_deg, shift.y * vfov_deg / small_h as f64);
        self.last = Some((pan, tilt, response));
        if response < MIN_RESPONSE {
            return Ok(self.moved);
        }
        let turned = pan.hypot(tilt) > MOVED_TOLERANCE_DEG;
        if turned != self.moved {
            let (since, p0, t0) = *self.since.get_or_insert((t, pan, tilt));
            if turned && (pan - p0).hypot(tilt - t0) > MOVED_CONSISTENT_DEG {
                // Another turn than a moment ago: not a camera that moved; start again here.
                self.since = Some((t, pan, tilt));
            } else if t - since >= MOVED_RAISE_AFTER_US {
                self.moved = turned;
                self.since = None;
            }
        } else {
            self.since = None;
        }
        Ok(self.moved)
    }
}

/// One frame's measures on the grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageMeasures {
    pub mean_luma: f64,
    pub spread_luma: f64,
    pub saturated_share: f64,
    /// Mean absolute difference to the previous frame's grid (None for the first frame).
    pub mean_change: Option<f64>,
    /// The median over the cells not covered of their sharpness against their references
    /// (None while the references warm up).
    pub sharpness_ratio: Option<f64>,
    /// The columns (bit 0 = the leftmost) with [`COVER_CELLS_PER_COLUMN`] covered cells in
    /// this frame.
    pub covered_columns: u8,
}

impl ImageMeasures {
    fn condition(&self) -> Option<ImageFault> {
        // A clipped image (black or white) repeats itself without being frozen: it is judged
        // by its content first.
        // Dark; saturated; or every column covered at once (a cap of any colour over the
        // whole lens — a white-out is flat too, and says more as "blinded").
        if self.mean_luma < DARK_MEAN && self.spread_luma < DARK_SPREAD {
            Some(ImageFault::DarkOrCovered)
        } else if self.saturated_share > BLINDED_SHARE {
            Some(ImageFault::Blinded)
        } else if self.covered_columns == (1u16 << CELL_COLUMNS).wrapping_sub(1) as u8 {
            Some(ImageFault::DarkOrCovered)
        } else if self.mean_change == Some(0.0) {
            Some(ImageFault::Frozen)
        } else if self.sharpness_ratio.is_some_and(|r| r < BLUR_RATIO) {
            Some(ImageFault::Blurred)
        } else {
            None
        }
    }
}

/// Each cell's measures and references, and the columns' cover state.
#[derive(Debug)]
struct Cells {
    sharpness: [f64; CELLS],
    contrast: [f64; CELLS],
    reference_sharpness: [f64; CELLS],
    reference_contrast: [f64; CELLS],
    /// Stream time of the first good frame in the references, and of the latest.
    warm_since_us: Option<i64>,
    warm_frames: u32,
    last_us: Option<i64>,
    /// Per column: lost (covered long enough), and since when its state has been changing.
    column_lost: [bool; CELL_COLUMNS],
    column_since_us: [Option<i64>; CELL_COLUMNS],
}

impl Default for Cells {
    fn default() -> Self {
        Self {
            sharpness: [0.0; CELLS],
            contrast: [0.0; CELLS],
            reference_sharpness: [0.0; CELLS],
            reference_contrast: [0.0; CELLS],
            warm_since_us: None,
            warm_frames: 0,
            last_us: None,
            column_lost: [false; CELL_COLUMNS],
            column_since_us: [None; CELL_COLUMNS],
        }
    }
}

impl Cells {
    fn warm(&self, t: i64) -> bool {
        self.warm_since_us.is_some_and(|s| t - s >= REFERENCE_WARM_UP_US)
    }

    fn covered(&self, c: usize) -> bool {
        self.contrast[c] < COVER_CONTRAST_ABS && self.contrast[c] < COVER_CONTRAST_RATIO * self.reference_contrast[c]
    }

    /// This frame's covered columns and the median sharpness ratio of the cells not covered.
    fn judge(&self, t: i64) -> (u8, Option<f64>) {
        if !self.warm(t) {
            return (0, None);
        }
        let mut covered = 0u8;
        let mut ratios = [0.0f64; CELLS];
        let mut n = 0;
        for col in 0..CELL_COLUMNS {
            let mut k = 0;
            for row in 0..CELL_ROWS {
                let c = row * CELL_COLUMNS + col;
                if self.covered(c) {
                    k += 1;
                } else {
                    // A floor of half a grey level: a cell flat by nature says nothing of focus.
                    ratios[n] = self.sharpness[c] / self.reference_sharpness[c].max(0.5);
                    n += 1;
                }
            }
            if k >= COVER_CELLS_PER_COLUMN {
                covered |= 1 << col;
            }
        }
        let ratio = (n > 0).then(|| {
            let r = &mut ratios[..n];
            r.sort_by(f64::total_cmp);
            if n % 2 == 1 {
                r[n / 2]
            } else {
                0.5 * (r[n / 2 - 1] + r[n / 2])
            }
        });
        (covered, ratio)
    }

    /// Moves the references towards this frame's good cells (`sound`: no whole-image
    /// condition; covered cells and a blurred frame are left out).
    fn learn(&mut self, t: i64, sound: bool) {
        let dt = self.last_us.map_or(0, |l| (t - l).max(0));
        self.last_us = Some(t);
        if !sound {
            return;
        }
        if !self.warm(t) {
            // The first second: the plain mean of its frames.
            self.warm_since_us.get_or_insert(t);
            self.warm_frames += 1;
            let a = 1.0 / self.warm_frames as f64;
            for c in 0..CELLS {
                self.reference_sharpness[c] += a * (self.sharpness[c] - self.reference_sharpness[c]);
                self.reference_contrast[c] += a * (self.contrast[c] - self.reference_contrast[c]);
            }
            return;
        }
        let a = (dt as f64 / REFERENCE_TAU_US).min(1.0);
        for c in 0..CELLS {
            if !self.covered(c) {
                self.reference_sharpness[c] += a * (self.sharpness[c] - self.reference_sharpness[c]);
                self.reference_contrast[c] += a * (self.contrast[c] - self.reference_contrast[c]);
            }
        }
    }

    /// Steps each column's lost state with this frame's covered columns.
    fn step_columns(&mut self, t: i64, covered: u8) {
        for col in 0..CELL_COLUMNS {
            let now = covered & (1 << col) != 0;
            if now == self.column_lost[col] {
                self.column_since_us[col] = None;
                continue;
            }
            let since = *self.column_since_us[col].get_or_insert(t);
            let hold = if now { COVER_RAISE_AFTER_US } else { COVER_CLEAR_AFTER_US };
            if t - since >= hold {
                self.column_lost[col] = now;
                self.column_since_us[col] = None;
            }
        }
    }

    /// The widest run of columns not lost, less half a column at each side next to a lost one
    /// (the cover's edge lies somewhere in its column); `None` when no column is left.
    fn seen(&self) -> Option<SeenSpan> {
        let (mut best, mut run) = ((0, 0), (0, 0));
        for col in 0..CELL_COLUMNS {
            if self.column_lost[col] {
                run = (col + 1, col + 1);
            } else {
                run.1 = col + 1;
                if run.1 - run.0 > best.1 - best.0 {
                    best = run;
                }
            }
        }
        if best.1 == best.0 {
            return None;
        }
        let half = 0.5 / CELL_COLUMNS as f64;
        let from = best.0 as f64 / CELL_COLUMNS as f64 + if best.0 > 0 { half } else { 0.0 };
        let to = best.1 as f64 / CELL_COLUMNS as f64 - if best.1 < CELL_COLUMNS { half } else { 0.0 };
        Some(SeenSpan { from, to })
    }

    fn any_lost(&self) -> bool {
        self.column_lost.iter().any(|&l| l)
    }
}

/// The image diagnosis of one camera, fed every frame its worker processes.
#[derive(Debug, Default)]
pub struct ImageDiagnosis {
    previous: Vec<u8>,
    grid: Vec<u8>,
    /// The condition seen and since when (stream µs).
    condition: Option<(ImageFault, i64)>,
    /// Good frames since (stream µs), while a fault stands.
    good_since: Option<i64>,
    fault: Option<ImageFault>,
    cells: Cells,
    pub last: Option<ImageMeasures>,
    /// The turn against the reference frame, when the camera's field of view is known.
    pub alignment: Option<Alignment>,
}

impl ImageDiagnosis {
    pub fn new() -> Self {
        Self { previous: Vec::with_capacity(GRID), grid: Vec::with_capacity(GRID), ..Default::default() }
    }

    /// With the moved-camera check, for a camera of this horizontal field of view.
    pub fn with_alignment(mut self, hfov_deg: f64) -> Self {
        self.alignment = Some(Alignment::new(hfov_deg));
        self
    }

    /// The fault standing now, if any: the whole image's first, then a cover of every column,
    /// a turn, and a partial cover.
    pub fn fault(&self) -> Option<ImageFault> {
        self.fault
            .or_else(|| self.cells.seen().is_none().then_some(ImageFault::DarkOrCovered))
            .or(self.alignment.as_ref().filter(|a| a.moved()).map(|_| ImageFault::Moved))
            .or_else(|| self.cells.any_lost().then_some(ImageFault::PartlyCovered))
    }

    /// What the camera still sees of its width: all of it, part of it (a partial cover), or
    /// nothing (any other fault).
    pub fn seen(&self) -> Option<SeenSpan> {
        match self.fault() {
            None => Some(SeenSpan::FULL),
            Some(ImageFault::PartlyCovered) => self.cells.seen(),
            Some(_) => None,
        }
    }

    /// Every check on one BGR frame: [`Self::observe`] on its pixels, then (while the image
    /// itself is sound) the turn against the reference. Returns the fault standing after it,
    /// and whether that changed with this frame.
    pub fn observe_image(
        &mut self,
        image: &opencv::core::Mat,
        captured: CaptureTime,
    ) -> opencv::Result<(Option<ImageFault>, bool)> {
        use opencv::prelude::*;
        let before = self.fault();
        let Some(bytes) = crate::capture::frame_bytes(image) else {
            return Ok((before, false));
        };
        self.observe(bytes, image.cols() as u32, image.rows() as u32, captured);
        // A partial cover does not stop it: the cover is flat, and the edges left carry it.
        if self.fault.is_none() && self.condition.is_none() {
            if let Some(a) = &mut self.alignment {
                a.observe(image, captured)?;
            }
        }
        let now = self.fault();
        Ok((now, now != before))
    }

    /// Measures one BGR frame (`bytes`, `w`×`h`, continuous) and returns the fault standing
    /// after it, and whether that changed with this frame.
    pub fn observe(&mut self, bytes: &[u8], w: u32, h: u32, captured: CaptureTime) -> (Option<ImageFault>, bool) {
        let t = captured.stream_us;
        let before = self.fault();
        let mut m = self.measure(bytes, w as usize, h as usize);
        (m.covered_columns, m.sharpness_ratio) = self.cells.judge(t);
        self.last = Some(m);
        let condition = m.condition();
        match condition {
            Some(c) => {
                self.good_since = None;
                let since = match self.condition {
                    Some((held, since)) if held == c => since,
                    _ => t,
                };
                self.condition = Some((c, since));
                if t - since >= c.hold_us() {
                    self.fault = Some(c);
                }
            }
            None => {
                self.condition = None;
                if let Some(f) = self.fault {
                    let since = *self.good_since.get_or_insert(t);
                    if t - since >= f.hold_us() {
                        self.fault = None;
                        self.good_since = None;
                    }
                }
            }
        }
        // Columns are judged while the whole image is sound; the references learn only then.
        let sound = condition.is_none() && self.fault.is_none();
        if sound {
            self.cells.step_columns(t, m.covered_columns);
        }
        self.cells.learn(t, sound);
        let now = self.fault();
        (now, now != before)
    }

    fn measure(&mut self, bytes: &[u8], w: usize, h: usize) -> ImageMeasures {
        std::mem::swap(&mut self.previous, &mut self.grid);
        self.grid.clear();
        let empty = ImageMeasures {
            mean_luma: 0.0,
            spread_luma: 0.0,
            saturated_share: 0.0,
            mean_change: None,
            sharpness_ratio: None,
            covered_columns: 0,
        };
        if w < 3 || h < 3 || bytes.len() < w * h * 3 {
            return empty;
        }
        // BT.601 luma from BGR, in integers.
        let luma = |x: usize, y: usize| {
            let p = (y * w + x) * 3;
            let (b, g, r) = (bytes[p] as u32, bytes[p + 1] as u32, bytes[p + 2] as u32);
            ((29 * b + 150 * g + 77 * r + 128) >> 8) as i32
        };
        // A grid of at most 80 × 45 points, centred in its cells; the cells of the blur and
        // cover checks gather whole columns and rows of it.
        let (nx, ny) = (w.min(80), h.min(45));
        let (mut sum, mut sum2, mut saturated) = (0u64, 0u64, 0usize);
        let mut cell_sum = [0.0f64; CELLS];
        let mut cell_sum2 = [0.0f64; CELLS];
        let mut cell_sharp = [0.0f64; CELLS];
        let mut cell_n = [0u32; CELLS];
        for j in 0..ny {
            let y = ((2 * j + 1) * h / (2 * ny)).clamp(1, h - 2);
            let row = j * CELL_ROWS / ny;
            for i in 0..nx {
                let x = ((2 * i + 1) * w / (2 * nx)).clamp(1, w - 2);
                let l = luma(x, y);
                self.grid.push(l as u8);
                sum += l as u64;
                sum2 += (l as u64) * (l as u64);
                saturated += usize::from(l >= SATURATED as i32);
                let c = row * CELL_COLUMNS + i * CELL_COLUMNS / nx;
                let sharp = (luma(x + 1, y) - luma(x - 1, y)).abs() + (luma(x, y + 1) - luma(x, y - 1)).abs();
                cell_sum[c] += l as f64;
                cell_sum2[c] += (l * l) as f64;
                cell_sharp[c] += sharp as f64;
                cell_n[c] += 1;
            }
        }
        for c in 0..CELLS {
            let n = cell_n[c].max(1) as f64;
            let mean = cell_sum[c] / n;
            self.cells.sharpness[c] = cell_sharp[c] / n;
            self.cells.contrast[c] = (cell_sum2[c] / n - mean * mean).max(0.0).sqrt();
        }
        let n = self.grid.len() as f64;
        let mean = sum as f64 / n;
        let spread = (sum2 as f64 / n - mean * mean).max(0.0).sqrt();
        let mean_change = (self.previous.len() == self.grid.len()).then(|| {
            let d: u64 = self.previous.iter().zip(&self.grid).map(|(&a, &b)| a.abs_diff(b) as u64).sum();
            d as f64 / n
        });
        ImageMeasures {
            mean_luma: mean,
            spread_luma: spread,
            saturated_share: saturated as f64 / n,
            mean_change,
            ..empty
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::{Instant, SystemTime};

    fn at(us: i64) -> CaptureTime {
        CaptureTime { mono: Instant::now(), utc: SystemTime::now(), stream_us: us }
    }

    /// A textured frame that changes with `k`.
    fn frame(w: usize, h: usize, k: usize) -> Vec<u8> {
        (0..w * h * 3).map(|i| ((i / 3 * 7 + (i / 3 / w) * 13 + k * 5) % 200 + 20) as u8).collect()
    }

    #[test]
    fn a_frozen_stream_raises_within_the_raise_time_and_clears_after_it() {
        let (w, h) = (320, 180);
        let mut d = ImageDiagnosis::new();
        let period = 33_333;
        for k in 0..30 {
            assert_eq!(d.observe(&frame(w, h, k), w as u32, h as u32, at(k as i64 * period)).0, None);
        }
        let still = frame(w, h, 29);
        let mut raised_at = None;
        for k in 30..60 {
            if d.observe(&still, w as u32, h as u32, at(k as i64 * period)).0 == Some(ImageFault::Frozen) {
                raised_at.get_or_insert(k);
            }
        }
        let raised_after_s = (raised_at.expect("never raised") - 29) as f64 * period as f64 / 1e6;
        assert!((0.3..=0.4).contains(&raised_after_s), "raised {raised_after_s} s after the last change");
        let mut cleared_at = None;
        for k in 60..90 {
            if d.observe(&frame(w, h, k), w as u32, h as u32, at(k as i64 * period)).0.is_none() {
                cleared_at.get_or_insert(k);
            }
        }
        let cleared_after_s = (cleared_at.expect("never cleared") - 60) as f64 * period as f64 / 1e6;
        assert!((0.3..=0.4).contains(&cleared_after_s), "cleared {cleared_after_s} s after the stream moved");
    }

    #[test]
    fn black_and_white_out_frames_are_faults_and_a_dim_textured_scene_is_not() {
        let (w, h) = (160, 90);
        let mut d = ImageDiagnosis::new();
        let run = |d: &mut ImageDiagnosis, f: &dyn Fn(usize) -> Vec<u8>| {
            let mut last = None;
            for k in 0..20 {
                last = d.observe(&f(k), w as u32, h as u32, at(k as i64 * 40_000)).0;
            }
            last
        };
        // Black with a little sensor noise (so not frozen).
        let black = |k: usize| (0..w * h * 3).map(|i| ((i * 31 + k * 17) % 5) as u8).collect::<Vec<u8>>();
        assert_eq!(run(&mut d, &black), Some(ImageFault::DarkOrCovered));
        let mut d = ImageDiagnosis::new();
        let white = |k: usize| (0..w * h * 3).map(|i| 251 + ((i + k) % 4) as u8).collect::<Vec<u8>>();
        assert_eq!(run(&mut d, &white), Some(ImageFault::Blinded), "{:?}", d.last);
        // Night: mean ~12 but with structure (lights, markings): spread well above 8.
        let mut d = ImageDiagnosis::new();
        let night =
            |k: usize| (0..w * h * 3).map(|i| if (i / 3) % 37 < 3 { 120 } else { ((i + k) % 4) as u8 }).collect();
        assert_eq!(run(&mut d, &night), None);
    }

    /// Every frame of every shared video, unaltered: no fault from start to end. Then faults
    /// injected into the same real frames — a frame repeated, the image blacked out with the
    /// sensor's noise, saturated — are raised within 0.5 s of stream time and cleared within
    /// 0.5 s of the stream coming back.
    #[test]
    fn no_fault_on_the_shared_footage_and_injected_faults_within_half_a_second() {
        use opencv::prelude::*;
        let dir = crate::assets::default_footage_dir();
        let mut videos: Vec<_> = std::fs::read_dir(&dir)
            .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "mp4"))
            .collect();
        videos.sort();
        assert!(!videos.is_empty(), "no video in {}", dir.display());
        for v in &videos {
            let mut cap =
                opencv::videoio::VideoCapture::from_file(v.to_str().unwrap(), opencv::videoio::CAP_ANY).unwrap();
            let fps = cap.get(opencv::videoio::CAP_PROP_FPS).unwrap();
            let period_us = (1e6 / fps).round() as i64;
            let mut frames: Vec<Vec<u8>> = Vec::new();
            let (mut w, mut h) = (0, 0);
            let mut m = opencv::core::Mat::default();
            while cap.read(&mut m).unwrap() && !m.empty() {
                (w, h) = (m.cols() as u32, m.rows() as u32);
                frames.push(crate::capture::frame_bytes(&m).unwrap().to_vec());
            }
            let mut d = ImageDiagnosis::new();
            let (mut min_change, mut min_spread, mut min_mean) = (f64::MAX, f64::MAX, f64::MAX);
            for (k, f) in frames.iter().enumerate() {
                let (fault, _) = d.observe(f, w, h, at(k as i64 * period_us));
                assert_eq!(fault, None, "{}: frame {k}: {:?}", v.display(), d.last);
                let l = d.last.unwrap();
                min_change = min_change.min(l.mean_change.unwrap_or(f64::MAX));
                min_spread = min_spread.min(l.spread_luma);
                min_mean = min_mean.min(l.mean_luma);
            }
            eprintln!(
                "{}: {} frames, no fault; smallest change {min_change:.2}, spread {min_spread:.1}, mean {min_mean:.1}",
                v.file_name().unwrap().to_string_lossy(),
                frames.len()
            );
            // Faults injected at frame 60 for 1.5 s, then the real stream again.
            let len = (1_500_000 / period_us) as usize;
            let black = |f: &Vec<u8>, k: usize| {
                f.iter().enumerate().map(|(i, &p)| (p / 40 + ((i + k) % 3) as u8) / 2).collect()
            };
            let white = |f: &Vec<u8>, _k: usize| f.iter().map(|&p| p.saturating_add(200)).collect();
            let still = |_f: &Vec<u8>, _k: usize| frames[60].clone();
            type Alter<'a> = &'a dyn Fn(&Vec<u8>, usize) -> Vec<u8>;
            let faults: [(ImageFault, Alter); 3] =
                [(ImageFault::Frozen, &still), (ImageFault::DarkOrCovered, &black), (ImageFault::Blinded, &white)];
            for (want, alter) in faults {
                let mut d = ImageDiagnosis::new();
                let (mut raised, mut cleared) = (None, None);
                for (k, f) in frames.iter().enumerate().take(60 + 2 * len) {
                    let altered = (60..60 + len).contains(&k);
                    let img = if altered { alter(f, k) } else { f.clone() };
                    let (fault, _) = d.observe(&img, w, h, at(k as i64 * period_us));
                    if altered && fault == Some(want) {
                        raised.get_or_insert(k);
                    }
                    if k >= 60 + len && raised.is_some() && fault.is_none() {
                        cleared.get_or_insert(k);
                    }
                }
                let s = |k: Option<usize>, from: usize| k.map(|k| (k - from) as f64 * period_us as f64 / 1e6);
                let (r, c) = (s(raised, 60), s(cleared, 60 + len));
                assert!(r.is_some_and(|r| r <= 0.5), "{}: {want:?} raised after {r:?} s", v.display());
                assert!(c.is_some_and(|c| c <= 0.5), "{}: {want:?} cleared after {c:?} s", v.display());
            }
        }
    }

    /// Blur and covers, on the shared footage: the first 2 s as they are, then for 3 s a
    /// Gaussian blur (σ = 1.5 px at 640 wide, scaled with the width), a flat grey cap over the
    /// left half (the sensor's ±2 levels of noise), a black one over the right half, or a grey
    /// cap over the whole lens; then the real frames again. Each is raised within 2 s (the
    /// whole cap within 0.5 s) and cleared within 2 s, and a half cover leaves the camera the
    /// other half, less half a column.
    #[test]
    fn blur_and_covers_are_raised_and_cleared_within_two_seconds_and_a_half_cover_shrinks_the_view() {
        use opencv::core::{Mat, Size, BORDER_DEFAULT};
        use opencv::prelude::*;
        let dir = crate::assets::default_footage_dir();
        for name in ["elevated-along-road-1.mp4", "roadside-along-road-1.mp4", "roadside-along-road-2.mp4"] {
            let path = dir.join(name);
            let mut cap =
                opencv::videoio::VideoCapture::from_file(path.to_str().unwrap(), opencv::videoio::CAP_ANY).unwrap();
            let p = (1e6 / cap.get(opencv::videoio::CAP_PROP_FPS).unwrap()).round() as i64;
            let mut frames = Vec::new();
            let mut m = Mat::default();
            while cap.read(&mut m).unwrap() && !m.empty() && (frames.len() as i64) * p < 7_500_000 {
                frames.push(m.try_clone().unwrap());
            }
            let (start, len) = ((2_000_000 / p) as usize, (3_000_000 / p) as usize);
            assert!(frames.len() > start + len + (2_000_000 / p) as usize, "{name}: too short");
            let cap_over = |m: &Mat, k: usize, x0: f64, x1: f64, level: u8| {
                let mut out = m.try_clone().unwrap();
                let (w, h) = (m.cols(), m.rows());
                let (a, b) = ((x0 * w as f64) as i32, (x1 * w as f64) as i32);
                let bytes = out.data_bytes_mut().unwrap();
                for y in 0..h {
                    for x in a..b {
                        let i = ((y * w + x) * 3) as usize;
                        let noise = ((x as usize * 7 + y as usize * 13 + k * 5) % 5) as u8;
                        let v = level.saturating_add(noise).saturating_sub(2);
                        bytes[i..i + 3].copy_from_slice(&[v, v, v]);
                    }
                }
                out
            };
            let blur = |m: &Mat, _k: usize| {
                let sigma = 1.5 * m.cols() as f64 / 640.0;
                let mut out = Mat::default();
                opencv::imgproc::gaussian_blur(m, &mut out, Size::new(0, 0), sigma, sigma, BORDER_DEFAULT).unwrap();
                out
            };
            type Alter<'a> = &'a dyn Fn(&Mat, usize) -> Mat;
            let grey_left = |m: &Mat, k: usize| cap_over(m, k, 0.0, 0.5, 128);
            let black_right = |m: &Mat, k: usize| cap_over(m, k, 0.5, 1.0, 2);
            let grey_all = |m: &Mat, k: usize| cap_over(m, k, 0.0, 1.0, 128);
            // (what, the alteration, the fault, raised within (s), the view then claimed)
            type Case<'a> = (&'a str, Alter<'a>, ImageFault, f64, Option<(f64, f64)>);
            let cases: [Case; 4] = [
                ("blur", &blur, ImageFault::Blurred, 2.0, None),
                ("grey cap over the left half", &grey_left, ImageFault::PartlyCovered, 2.0, Some((0.5625, 1.0))),
                ("black cap over the right half", &black_right, ImageFault::PartlyCovered, 2.0, Some((0.0, 0.4375))),
                ("grey cap over the whole lens", &grey_all, ImageFault::DarkOrCovered, 0.5, None),
            ];
            for (what, alter, want, within_s, span) in cases {
                let mut d = ImageDiagnosis::new();
                let (mut raised, mut cleared, mut seen) = (None, None, None);
                for (k, m) in frames.iter().enumerate() {
                    let altered = (start..start + len).contains(&k);
                    let img = if altered { alter(m, k) } else { m.try_clone().unwrap() };
                    let (fault, _) = d.observe_image(&img, at(k as i64 * p)).unwrap();
                    let s = |k: usize, from: usize| (k - from) as f64 * p as f64 / 1e6;
                    if !altered && k < start {
                        assert_eq!(fault, None, "{name}: {what}: frame {k} before: {:?}", d.last);
                    }
                    if altered && fault == Some(want) && raised.is_none() {
                        raised = Some(s(k, start));
                    }
                    if altered && fault == Some(want) {
                        seen = d.seen().map(|v| (v.from, v.to));
                    }
                    if k >= start + len && raised.is_some() && fault.is_none() && cleared.is_none() {
                        cleared = Some(s(k, start + len));
                    }
                }
                eprintln!("{name}: {what}: raised after {raised:?} s, cleared after {cleared:?} s, sees {seen:?}");
                assert!(raised.is_some_and(|r| r <= within_s), "{name}: {what}: raised after {raised:?} s");
                assert!(cleared.is_some_and(|c| c <= 2.0), "{name}: {what}: cleared after {cleared:?} s");
                assert_eq!(seen, span, "{name}: {what}: the view it claims");
            }
        }
    }

    /// A turned camera, on the shared footage: every frame of each video unaltered raises
    /// nothing (the reference is its first frame); the same frames shifted as a pan or a tilt
    /// of 1°, 2° and 5° for 3 s (warpAffine, the border replicated) raise "moved" within 2 s
    /// and clear it within 2 s of the shift ending.
    #[test]
    fn a_turned_camera_is_moved_within_two_seconds_and_the_footage_never_is() {
        use opencv::core::{Mat, Scalar, Size, BORDER_REPLICATE, CV_64F};
        use opencv::prelude::*;
        let dir = crate::assets::default_footage_dir();
        // The demo's fields of view for its two videos (configs/demo.toml); the third is taken
        // as the wider one.
        let videos = [
            ("elevated-along-road-1.mp4", 22.5),
            ("roadside-along-road-1.mp4", 80.0),
            ("roadside-along-road-2.mp4", 80.0),
        ];
        let read = |name: &str, each: &mut dyn FnMut(usize, &Mat, i64)| {
            let path = dir.join(name);
            let mut cap =
                opencv::videoio::VideoCapture::from_file(path.to_str().unwrap(), opencv::videoio::CAP_ANY).unwrap();
            let period_us = (1e6 / cap.get(opencv::videoio::CAP_PROP_FPS).unwrap()).round() as i64;
            let mut m = Mat::default();
            let mut k = 0;
            while cap.read(&mut m).unwrap() && !m.empty() {
                each(k, &m, period_us);
                k += 1;
            }
        };
        for (name, hfov) in videos {
            let mut d = ImageDiagnosis::new().with_alignment(hfov);
            let mut worst: f64 = 0.0;
            // The first 11 s are kept for the turned runs below (decoded once).
            let (mut kept, mut period_us) = (Vec::new(), 0);
            read(name, &mut |k, m, p| {
                period_us = p;
                if (k as i64) * p < 11_000_000 {
                    kept.push(m.try_clone().unwrap());
                }
                let (fault, _) = d.observe_image(m, at(k as i64 * p)).unwrap();
                assert_eq!(fault, None, "{name}: frame {k}: {:?} {:?}", d.last, d.alignment.as_ref().unwrap().last);
                if let Some((pan, tilt, r)) = d.alignment.as_ref().unwrap().last {
                    if r >= MIN_RESPONSE {
                        worst = worst.max(pan.hypot(tilt));
                    }
                }
            });
            eprintln!("{name}: no fault; the largest measured turn {worst:.3}° (tolerance {MOVED_TOLERANCE_DEG}°)");
            for (axis, deg) in [("pan", 1.0), ("pan", 2.0), ("pan", 5.0), ("tilt", 1.0), ("tilt", 2.0), ("tilt", 5.0)] {
                let mut d = ImageDiagnosis::new().with_alignment(hfov);
                let (mut raised, mut cleared) = (None, None);
                let mut shifted = Mat::default();
                let p = period_us;
                for (k, m) in kept.iter().enumerate() {
                    let (start, len) = ((2_000_000 / p) as usize, (3_000_000 / p) as usize);
                    let (w, h) = (m.cols() as f64, m.rows() as f64);
                    let vfov = 2.0 * ((hfov.to_radians() / 2.0).tan() * h / w).atan().to_degrees();
                    let (dx, dy) = if axis == "pan" { (deg / hfov * w, 0.0) } else { (0.0, deg / vfov * h) };
                    let img = if (start..start + len).contains(&k) {
                        let t = Mat::from_slice_2d(&[[1.0, 0.0, dx], [0.0, 1.0, dy]]).unwrap();
                        let mut t64 = Mat::default();
                        t.convert_to(&mut t64, CV_64F, 1.0, 0.0).unwrap();
                        opencv::imgproc::warp_affine(
                            m,
                            &mut shifted,
                            &t64,
                            Size::new(m.cols(), m.rows()),
                            opencv::imgproc::INTER_LINEAR,
                            BORDER_REPLICATE,
                            Scalar::default(),
                        )
                        .unwrap();
                        &shifted
                    } else {
                        m
                    };
                    let (fault, _) = d.observe_image(img, at(k as i64 * p)).unwrap();
                    let s = |k: usize, from: usize| (k - from) as f64 * p as f64 / 1e6;
                    if (start..start + len).contains(&k) && fault == Some(ImageFault::Moved) && raised.is_none() {
                        raised = Some(s(k, start));
                    }
                    if k >= start + len && raised.is_some() && fault.is_none() && cleared.is_none() {
                        cleared = Some(s(k, start + len));
                    }
                }
                assert!(raised.is_some_and(|r| r <= 2.0), "{name}: {axis} {deg}°: raised after {raised:?} s");
                assert!(cleared.is_some_and(|c| c <= 2.0), "{name}: {axis} {deg}°: cleared after {cleared:?} s");
                eprintln!(
                    "{name}: {axis} {deg}°: raised after {:.2} s, cleared after {:.2} s",
                    raised.unwrap(),
                    cleared.unwrap()
                );
            }
        }
    }
}
