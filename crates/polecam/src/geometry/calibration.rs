//! The per-camera calibration file (`calibration/<camera>.toml`): the reference line, the
//! distance polynomial and its valid s-range, and where it came from.
//!
//! ```toml
//! format_version = 1
//! camera = "left"
//! image_width = 640
//! image_height = 352
//! [reference_line]
//! points = [[420.0, 352.0], [262.0, 120.0]]   # camera end first
//! [distance]
//! order = 2
//! coefficients = [4.1, 0.05, 0.0009]          # d = w0 + w1 s + w2 s², metres
//! s_min = 0.0
//! s_max = 250.0
//! [provenance]
//! method = "assumptions"
//! notes = "…"
//! ```

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::ground::{GroundModel, Homography, RoadLine};
use super::{DistanceBasis, DistanceModel, ReferenceLine};

pub const FORMAT_VERSION: u32 = 1;

#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    #[error("calibration {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("calibration {path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("calibration {path}: key `{key}`: {why}")]
    Invalid { path: PathBuf, key: String, why: String },
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationFile {
    pub format_version: u32,
    pub camera: String,
    pub image_width: u32,
    pub image_height: u32,
    pub reference_line: ReferenceLineSection,
    pub distance: DistanceSection,
    #[serde(default)]
    pub residuals: Option<ResidualSection>,
    /// The lane-centre line on the ground; absent in files of the 1-D wizard (before the ground
    /// model), where objects fall back to the ray along the camera heading.
    #[serde(default)]
    pub road: Option<RoadSection>,
    /// The image → ground-plane homography, where the points spanned more than one lane.
    #[serde(default)]
    pub ground: Option<GroundSection>,
    #[serde(default)]
    pub provenance: Option<ProvenanceSection>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoadSection {
    /// The calibration origin (WGS84 degrees) the ground coordinates are relative to.
    pub origin_deg: [f64; 2],
    /// Lane-centre polyline, [East, North] metres from the origin, in the direction of
    /// increasing distance along the road.
    pub centre_line_m: Vec<[f64; 2]>,
    #[serde(default)]
    pub lane_width_m: Option<f64>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroundSection {
    /// Image (u, v, 1) → (East, North, w) metres from the origin.
    pub homography: [[f64; 3]; 3],
    /// Sign of w below the horizon.
    pub w_sign: f64,
    /// Calibrated range of distance along the road.
    pub along_min_m: f64,
    pub along_max_m: f64,
    pub points: usize,
    pub lanes: usize,
    /// The road the points cover across: from the outermost lanes' centres, half a lane width
    /// farther out (m, left of the road direction positive, as `lateral_m`). Objects beyond it
    /// are not on the calibrated road (a driveway, a lawn, a side street) and the ground model
    /// is extrapolated there; the CPM leaves them out. Absent in files written before it.
    #[serde(default)]
    pub lateral_min_m: Option<f64>,
    #[serde(default)]
    pub lateral_max_m: Option<f64>,
    /// Ground-position residuals (m): in-sample RMSE and leave-one-out RMSE, and the LOO RMSE
    /// of the along-road component alone (the one the distance suffers).
    pub rmse_m: f64,
    pub loo_cv_rmse_m: f64,
    pub loo_cv_along_rmse_m: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReferenceLineSection {
    pub points: Vec<[f64; 2]>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DistanceSection {
    /// `polynomial` (d = wᵀφ(s), the default) or `inverse` (1/d = wᵀφ(s)).
    #[serde(default)]
    pub basis: DistanceBasis,
    pub order: usize,
    pub coefficients: Vec<f64>,
    pub s_min: f64,
    pub s_max: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResidualSection {
    pub points: usize,
    pub rmse_m: f64,
    pub max_abs_m: f64,
    #[serde(default)]
    pub loo_cv_rmse_m: Option<f64>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProvenanceSection {
    pub method: String,
    #[serde(default)]
    pub created_utc: Option<String>,
    #[serde(default)]
    pub inputs: Vec<String>,
    #[serde(default)]
    pub notes: Option<String>,
}

/// A loaded, validated calibration.
#[derive(Debug, Clone)]
pub struct Calibration {
    pub path: PathBuf,
    pub camera: String,
    pub image_width: u32,
    pub image_height: u32,
    pub line: ReferenceLine,
    pub distance: DistanceModel,
    /// The lane centre on the ground, when the file has one.
    pub road: Option<RoadLine>,
    pub homography: Option<Homography>,
    pub file: CalibrationFile,
}

impl Calibration {
    pub fn load(path: &Path) -> Result<Self, CalibrationError> {
        let text =
            std::fs::read_to_string(path).map_err(|source| CalibrationError::Read { path: path.to_owned(), source })?;
        Self::from_toml(&text, path)
    }

    pub fn from_toml(text: &str, path: &Path) -> Result<Self, CalibrationError> {
        let file: CalibrationFile = toml::from_str(text)
            .map_err(|e| CalibrationError::Parse { path: path.to_owned(), message: e.to_string() })?;
        Self::from_file(file, path)
    }

    pub fn from_file(file: CalibrationFile, path: &Path) -> Result<Self, CalibrationError> {
        let bad = |key: &str, why: String| CalibrationError::Invalid { path: path.to_owned(), key: key.into(), why };
        if file.format_version != FORMAT_VERSION {
            return Err(bad(
                "format_version",
                format!("{} is not supported (expected {FORMAT_VERSION})", file.format_version),
            ));
        }
        if file.image_width == 0 || file.image_height == 0 {
            return Err(bad("image_width/image_height", "must be positive".into()));
        }
        let pts: Vec<(f64, f64)> = file.reference_line.points.iter().map(|p| (p[0], p[1])).collect();
        for (i, p) in pts.iter().enumerate() {
            if !(p.0.is_finite() && p.1.is_finite())
                || p.0 < 0.0
                || p.1 < 0.0
                || p.0 > file.image_width as f64
                || p.1 > file.image_height as f64
            {
                return Err(bad(
                    &format!("reference_line.points[{i}]"),
                    format!("({}, {}) lies outside the {}x{} image", p.0, p.1, file.image_width, file.image_height),
                ));
            }
        }
        let line = ReferenceLine::new(&pts).map_err(|e| bad("reference_line.points", e.to_string()))?;
        let d = &file.distance;
        let distance = DistanceModel::new(d.coefficients.clone(), d.order, d.s_min, d.s_max)
            .map_err(|e| bad("distance", e.to_string()))?
            .with_basis(d.basis);
        // Distance must grow with s over the calibrated range.
        if !distance.is_increasing() {
            return Err(bad(
                "distance.coefficients",
                format!("d(s) is not increasing over [{}, {}]", d.s_min, d.s_max),
            ));
        }
        let road = match &file.road {
            Some(r) => {
                let pts: Vec<(f64, f64)> = r.centre_line_m.iter().map(|p| (p[0], p[1])).collect();
                if pts.iter().any(|p| !(p.0.is_finite() && p.1.is_finite())) {
                    return Err(bad("road.centre_line_m", "has a non-finite coordinate".into()));
                }
                if r.origin_deg[0].abs() > 90.0 || r.origin_deg[1].abs() > 180.0 {
                    return Err(bad(
                        "road.origin_deg",
                        format!("{:?} is not a WGS84 position in degrees", r.origin_deg),
                    ));
                }
                Some(RoadLine::new(&pts).map_err(|e| bad("road.centre_line_m", e))?)
            }
            None => None,
        };
        let homography = match &file.ground {
            Some(g) => {
                if road.is_none() {
                    return Err(bad(
                        "ground",
                        "needs the [road] section (the lane centre the distance is measured along)".into(),
                    ));
                }
                if g.homography.iter().flatten().any(|x| !x.is_finite()) || !(g.w_sign == 1.0 || g.w_sign == -1.0) {
                    return Err(bad("ground.homography", "must be finite with w_sign = 1 or -1".into()));
                }
                if !(g.along_min_m < g.along_max_m) {
                    return Err(bad(
                        "ground.along_min_m",
                        format!("{} is not below along_max_m {}", g.along_min_m, g.along_max_m),
                    ));
                }
                Some(Homography { h: g.homography, w_sign: g.w_sign })
            }
            None => None,
        };
        Ok(Self {
            path: path.to_owned(),
            camera: file.camera.clone(),
            image_width: file.image_width,
            image_height: file.image_height,
            line,
            distance,
            road,
            homography,
            file,
        })
    }

    /// Distance (m) for a bottom-centre pixel and whether it was extrapolated, with its s.
    pub fn distance_at_pixel(&self, u: f64, v: f64) -> (f64, f64, bool) {
        let s = self.line.project(u, v);
        let (d, extrapolated) = self.distance.distance(s);
        (s, d, extrapolated)
    }

    /// The farthest calibrated distance along the road.
    pub fn max_distance_m(&self) -> f64 {
        match &self.file.ground {
            Some(g) if self.homography.is_some() => g.along_max_m,
            _ => self.distance.distance(self.distance.s_max).0,
        }
    }

    /// The ground model: the plane where the file has one (unless `prefer_line`), else the 1-D
    /// model on the lane centre — or, for a file without a road line, on the ray from the origin
    /// along the camera heading (the old behaviour; [`Calibration::ground_warning`] says so).
    pub fn ground_model(&self, heading_deg: f64, prefer_line: bool) -> GroundModel {
        let road = self.road.clone().unwrap_or_else(|| {
            let h = heading_deg.to_radians();
            RoadLine::new(&[(0.0, 0.0), (1000.0 * h.sin(), 1000.0 * h.cos())]).expect("a ray of 1 km has length")
        });
        match (&self.homography, &self.file.ground, prefer_line) {
            (Some(homography), Some(g), false) => {
                GroundModel::Plane { homography: *homography, road, along_range_m: (g.along_min_m, g.along_max_m) }
            }
            _ => GroundModel::Line { line: self.line.clone(), distance: self.distance.clone(), road },
        }
    }

    /// Why this file's objects are placed less truthfully than they could be, if they are.
    pub fn ground_warning(&self) -> Option<String> {
        match (&self.road, &self.homography) {
            (None, _) => Some(format!(
                "calibration {}: no [road] section (a file of the 1-D wizard): objects are placed on the ray from the pole along the camera heading; re-run `polecam calibrate` (with points in two lanes for the ground model)",
                self.path.display()
            )),
            (Some(_), None) => Some(format!(
                "calibration {}: no [ground] homography (points from one lane): every object is put on the calibrated lane; calibrate with points in two lanes so vehicles in other lanes are ranged in their own",
                self.path.display()
            )),
            _ => None,
        }
    }

    /// The calibration's own error along the road (m): the LOO-CV RMSE of the model in use.
    pub fn residual_rmse_m(&self, model: &GroundModel) -> f64 {
        match (model, &self.file.ground, &self.file.residuals) {
            (GroundModel::Plane { .. }, Some(g), _) => g.loo_cv_along_rmse_m,
            (_, _, Some(r)) => r.loo_cv_rmse_m.unwrap_or(r.rmse_m),
            _ => 0.0,
        }
    }

    /// The road across (m, left of the direction positive): `[ground] lateral_min_m..max_m`,
    /// or the calibrated lane alone (its centre ± half a lane width, 3.5 m where the file has
    /// none) in a file written before the road's extent.
    pub fn road_band_m(&self) -> (f64, f64) {
        let half = 0.5 * self.file.road.as_ref().and_then(|r| r.lane_width_m).unwrap_or(3.5);
        self.file.ground.as_ref().and_then(|g| g.lateral_min_m.zip(g.lateral_max_m)).unwrap_or((-half, half))
    }

    /// The calibration origin (WGS84 degrees) the ground coordinates are relative to.
    pub fn origin_deg(&self) -> Option<(f64, f64)> {
        self.file.road.as_ref().map(|r| (r.origin_deg[0], r.origin_deg[1]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
format_version = 1
camera = "left"
image_width = 640
image_height = 360
[reference_line]
points = [[320.0, 360.0], [320.0, 100.0]]
[distance]
order = 2
coefficients = [3.0, 0.05, 0.001]
s_min = 0.0
s_max = 250.0
"#;

    #[test]
    fn loads_and_projects() {
        let c = Calibration::from_toml(GOOD, Path::new("left.toml")).unwrap();
        let (s, d, ex) = c.distance_at_pixel(330.0, 260.0);
        assert!((s - 100.0).abs() < 1e-9);
        assert!((d - 18.0).abs() < 1e-9);
        assert!(!ex);
        assert!(c.distance_at_pixel(320.0, 50.0).2);
    }

    #[test]
    fn errors_name_the_key() {
        let e = Calibration::from_toml(&GOOD.replace("order = 2", "order = 3"), Path::new("x.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("x.toml") && e.contains("distance") && e.contains("above 2"), "{e}");
        let e = Calibration::from_toml(&GOOD.replace("[320.0, 100.0]", "[320.0, 900.0]"), Path::new("x.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("reference_line.points[1]"), "{e}");
        let e = Calibration::from_toml(&GOOD.replace("0.05, 0.001", "-0.5, 0.001"), Path::new("x.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("not increasing"), "{e}");
        let e =
            Calibration::from_toml(&GOOD.replace("camera =", "kamera ="), Path::new("x.toml")).unwrap_err().to_string();
        assert!(e.contains("kamera"), "{e}");
    }
}
