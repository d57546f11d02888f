//! The one place that knows where shared assets (models, videos, ASN.1 modules) live.
//!
//! Config values may start with `${assets}/`; it expands to, in order: the config key
//! `assets_dir`, the environment variable `POLECAM_ASSETS`, or the development default
//! `<repository>/../shared`. A site install sets one of the first two and points elsewhere.
//! Other relative paths are taken relative to the config file's own folder.

use std::path::{Path, PathBuf};

pub const ASSETS_VAR: &str = "${assets}";

/// The development default: the `shared/` folder beside the repository.
pub fn default_assets_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("POLECAM_ASSETS") {
        return PathBuf::from(dir);
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared")
}

/// Expands `${assets}` and resolves a relative path against `base_dir`.
pub fn resolve(value: &str, assets_dir: &Path, base_dir: &Path) -> PathBuf {
    if let Some(rest) = value.strip_prefix(ASSETS_VAR) {
        return assets_dir.join(rest.trim_start_matches('/'));
    }
    let p = Path::new(value);
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        base_dir.join(p)
    }
}

/// The repository this binary was built from (benchmarks and scripts a tool may run).
pub fn repo_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The Python that runs the project's Python tooling (ONNX Runtime's quantizer, the accuracy
/// bench): `POLECAM_PYTHON`, else the project's venv (`scripts/setup.sh` makes it), else
/// `python3` from the PATH.
pub fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("POLECAM_PYTHON") {
        return PathBuf::from(p);
    }
    let venv = repo_dir().join(".venv/bin/python");
    if venv.is_file() {
        venv
    } else {
        PathBuf::from("python3")
    }
}

/// The shared footage (`<assets>/data/videos`), the default for tools that need real frames.
pub fn default_footage_dir() -> PathBuf {
    default_assets_dir().join("data").join("videos")
}

/// The shared YOLOv8n model, the development default for `model.path`.
pub fn default_model() -> PathBuf {
    default_assets_dir().join("models").join("yolov8n-coco-fp32-dynamic.onnx")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn expands_assets_and_relative_paths() {
        let a = Path::new("/srv/assets");
        let b = Path::new("/etc/polecam");
        assert_eq!(resolve("${assets}/models/m.onnx", a, b), PathBuf::from("/srv/assets/models/m.onnx"));
        assert_eq!(resolve("calib/left.toml", a, b), PathBuf::from("/etc/polecam/calib/left.toml"));
        assert_eq!(resolve("/abs/x", a, b), PathBuf::from("/abs/x"));
    }
}
