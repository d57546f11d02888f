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
    #[serde(default)]
    pub provenance: Option<ProvenanceSection>,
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
    pub file: CalibrationFile,
}

impl Calibration {
    pub fn load(path: &Path) -> Result<Self, CalibrationError> {
        let text = std::fs::read_to_string(path).map_err(|source| CalibrationError::Read { path: path.to_owned(), source })?;
        Self::from_toml(&text, path)
    }

    pub fn from_toml(text: &str, path: &Path) -> Result<Self, CalibrationError> {
        let file: CalibrationFile =
            toml::from_str(text).map_err(|e| CalibrationError::Parse { path: path.to_owned(), message: e.to_string() })?;
        Self::from_file(file, path)
    }

    pub fn from_file(file: CalibrationFile, path: &Path) -> Result<Self, CalibrationError> {
        let bad = |key: &str, why: String| CalibrationError::Invalid { path: path.to_owned(), key: key.into(), why };
        if file.format_version != FORMAT_VERSION {
            return Err(bad("format_version", format!("{} is not supported (expected {FORMAT_VERSION})", file.format_version)));
        }
        if file.image_width == 0 || file.image_height == 0 {
            return Err(bad("image_width/image_height", "must be positive".into()));
        }
        let pts: Vec<(f64, f64)> = file.reference_line.points.iter().map(|p| (p[0], p[1])).collect();
        for (i, p) in pts.iter().enumerate() {
            if !(p.0.is_finite() && p.1.is_finite()) || p.0 < 0.0 || p.1 < 0.0 || p.0 > file.image_width as f64 || p.1 > file.image_height as f64 {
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
            return Err(bad("distance.coefficients", format!("d(s) is not increasing over [{}, {}]", d.s_min, d.s_max)));
        }
        Ok(Self {
            path: path.to_owned(),
            camera: file.camera.clone(),
            image_width: file.image_width,
            image_height: file.image_height,
            line,
            distance,
            file,
        })
    }

    /// Distance (m) for a bottom-centre pixel and whether it was extrapolated, with its s.
    pub fn distance_at_pixel(&self, u: f64, v: f64) -> (f64, f64, bool) {
        let s = self.line.project(u, v);
        let (d, extrapolated) = self.distance.distance(s);
        (s, d, extrapolated)
    }

    /// The farthest calibrated distance: the range of the camera's perception region.
    pub fn max_distance_m(&self) -> f64 {
        self.distance.distance(self.distance.s_max).0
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
        let e = Calibration::from_toml(&GOOD.replace("order = 2", "order = 3"), Path::new("x.toml")).unwrap_err().to_string();
        assert!(e.contains("x.toml") && e.contains("distance") && e.contains("above 2"), "{e}");
        let e = Calibration::from_toml(&GOOD.replace("[320.0, 100.0]", "[320.0, 900.0]"), Path::new("x.toml")).unwrap_err().to_string();
        assert!(e.contains("reference_line.points[1]"), "{e}");
        let e = Calibration::from_toml(&GOOD.replace("0.05, 0.001", "-0.5, 0.001"), Path::new("x.toml")).unwrap_err().to_string();
        assert!(e.contains("not increasing"), "{e}");
        let e = Calibration::from_toml(&GOOD.replace("camera =", "kamera ="), Path::new("x.toml")).unwrap_err().to_string();
        assert!(e.contains("kamera"), "{e}");
    }
}
