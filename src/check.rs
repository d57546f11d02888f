//! `polecam check --config C`: everything that can be verified before the unit starts —
//! config, calibrations, sources, model and runtime library, network endpoints — each problem
//! printed on its own line, so a site can fix them all in one go.

use std::path::Path;

use crate::config::{Config, SourceConfig};

/// One finding of the check.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Finding {
    pub ok: bool,
    /// Works, but not as configured (e.g. a fallback execution provider).
    pub warning: bool,
    pub what: String,
    pub detail: String,
}

fn ok(what: &str, detail: impl Into<String>) -> Finding {
    Finding { ok: true, warning: false, what: what.into(), detail: detail.into() }
}
fn warn(what: &str, detail: impl Into<String>) -> Finding {
    Finding { ok: true, warning: true, what: what.into(), detail: detail.into() }
}
fn bad(what: &str, detail: impl Into<String>) -> Finding {
    Finding { ok: false, warning: false, what: what.into(), detail: detail.into() }
}

/// Runs every check; the config must parse first (its own error names the key).
pub fn run(path: &Path) -> Vec<Finding> {
    let cfg = match Config::load(path) {
        Ok(c) => c,
        Err(e) => return vec![bad("config", e.to_string())],
    };
    let mut out = vec![ok("config", format!("{} parses and validates", path.display()))];
    for c in &cfg.cameras {
        let what = format!("camera '{}'", c.name);
        match crate::calibration::Calibration::load(&cfg.resolve(&c.calibration)) {
            Ok(cal) => out.push(ok(&what, format!("calibration {} ({:?}, k = {}, up to {:.0} m)", cal.path.display(), cal.distance.basis, cal.distance.order(), cal.max_distance_m()))),
            Err(e) => out.push(bad(&what, e.to_string())),
        }
        match &c.source {
            SourceConfig::V4l2 { device, .. } if !Path::new(device).exists() => out.push(bad(&what, format!("V4L2 device {device} does not exist (camera unplugged? udev rule installed?)"))),
            _ => match crate::capture::open_source(&c.source, |p| cfg.resolve(p)) {
                Ok(s) => out.push(ok(&what, format!("source {} opens", s.describe()))),
                Err(e) => out.push(bad(&what, e.to_string())),
            },
        }
    }
    let library = cfg.runtime.onnxruntime_library.as_ref().map(|p| cfg.resolve(p));
    match crate::detect::Detector::load(&cfg.model_path(), &cfg.model, library.as_deref()) {
        Ok(d) => {
            let f = if d.providers.fell_back() { warn } else { ok };
            out.push(ok("model", format!("{} loads; input {:?}", d.model_path.display(), d.fixed_input.map_or("dynamic H/W".to_string(), |s| format!("{}x{}", s.0, s.1)))));
            out.push(f("execution provider", d.providers.summary()));
        }
        Err(e) => out.push(bad("model / runtime", e.to_string())),
    }
    if let Some(url) = &cfg.obu.url {
        match v2x::link::parse_udp_url(url).and_then(|a| std::net::UdpSocket::bind(if a.is_ipv4() { "0.0.0.0:0" } else { "[::]:0" }).and_then(|s| s.connect(a)).map(|_| a).map_err(|e| e.to_string())) {
            Ok(a) => out.push(ok("OBU", format!("{url} resolves to {a} and a socket connects (UDP cannot tell whether the OBU listens)"))),
            Err(e) => out.push(bad("OBU", format!("{url}: {e}"))),
        }
    } else {
        out.push(bad("OBU", "no [obu] url: CPMs would be built but not sent"));
    }
    if let Some(m) = &cfg.merge {
        match v2x::link::parse_udp_url(&m.url) {
            Ok(a) => out.push(ok("merge output", format!("gate on camera '{}' → {a}", m.camera))),
            Err(e) => out.push(bad("merge output", e)),
        }
    }
    out
}
