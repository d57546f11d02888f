//! `polecam check --config C`: everything that can be verified before the unit starts —
//! config, calibrations, sources, model and runtime library, network endpoints — each problem
//! printed on its own line, so a site can fix them all in one go.

use std::path::Path;

use polecam::capture::SourceConfig;
use polecam::config::Config;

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

/// Runs every check. The config must validate first: each of its problems is a finding of
/// its own (naming the file, key and value).
pub fn findings(path: &Path) -> Vec<Finding> {
    let cfg = match Config::load(path) {
        Ok(c) => c,
        Err(e) => return e.problems().into_iter().map(|p| bad("config", format!("{}: {p}", path.display()))).collect(),
    };
    let mut out = vec![ok("config", format!("{} parses and validates", path.display()))];
    // Every CPM time is UTC: a clock the kernel does not call synchronised is said here, and
    // degrades health at run time where the site requires sync.
    match polecam::telemetry::health::HostClock::read() {
        Some(c) if c.synchronised => {
            out.push(ok("clock", format!("synchronised (kernel: maximum error {:.0} ms)", c.max_error_ms)))
        }
        Some(c) => out.push(warn(
            "clock",
            format!(
                "NOT synchronised (kernel: maximum error {:.0} ms): CPM times are UTC; run NTP, chrony or PTP{}",
                c.max_error_ms,
                if cfg.telemetry.clock_sync == polecam::telemetry::health::ClockSync::Required {
                    " (telemetry.clock_sync = \"required\": health will be degraded)"
                } else {
                    ""
                }
            ),
        )),
        None => out.push(warn("clock", "the kernel's synchronisation state cannot be read")),
    }
    for c in &cfg.cameras {
        let what = format!("camera '{}'", c.name);
        let cal = &c.calibration;
        let model = if cal.homography.is_some() { "ground plane" } else { "1-D line" };
        out.push(ok(
            &what,
            format!(
                "calibration {} ({model}; 1-D fit {:?}, k = {}; calibrated up to {:.0} m)",
                cal.path.display(),
                cal.distance.basis,
                cal.distance.order(),
                cal.max_distance_m()
            ),
        ));
        if let Some(w) = cal.ground_warning() {
            out.push(warn(&what, w));
        }
        // What the pole reports across the road: an installer who surveyed fewer lanes than
        // the road has sees it here (`polecam calibrate --road-lanes`).
        match cal.file.ground.as_ref().and_then(|g| g.lateral_min_m.zip(g.lateral_max_m)) {
            Some((lo, hi)) => out.push(ok(&what, format!("reports objects on the calibrated road, lateral {lo:+.1}..{hi:+.1} m of the calibrated lane's centre (left positive); beyond it they are tracked, not sent"))),
            None if cal.homography.is_some() => out.push(warn(&what, "the calibration names no road extent (a file from before it): objects at any lateral offset are sent; re-run `polecam calibrate` with points in every lane (or --road-lanes)".to_string())),
            None => {}
        }
        // The far field an installer cannot see otherwise: which distances of which lanes get
        // native pixels, at what inference cost.
        if c.far_field == polecam::roi::FarField::Auto {
            match cfg.far_field_plan(c) {
                Some(p) => out.push(ok(&what, format!(
                    "far field: {} native tile(s) {} see lateral {:+.1}..{:+.1} m from {:.0} to {:.0} m along, {} model-input px (model.far_field_budget_px {})",
                    p.tiles.len(), p.tiles.iter().map(|t| format!("{}x{}+{}+{}", t.width, t.height, t.x, t.y)).collect::<Vec<_>>().join(", "),
                    p.lateral_m.0, p.lateral_m.1, p.from_m, p.to_m, p.cost_px, cfg.model.far_field_budget_px
                ))),
                None => out.push(ok(&what, "far field: none planned (no ground plane, the near field is not downscaled, or it resolves cars out to the reporting range); a 1-D calibration gets one tile at the reference line's far end".to_string())),
            }
        }
        match &c.source {
            SourceConfig::V4l2 { device, .. } if !Path::new(device).exists() => out.push(bad(
                &what,
                format!("V4L2 device {device} does not exist (camera unplugged? udev rule installed?)"),
            )),
            _ => match polecam::capture::open_source(&c.source, |p| cfg.resolve(p)) {
                Ok(s) => out.push(ok(&what, format!("source {} opens", s.describe()))),
                Err(e) => out.push(bad(&what, e.to_string())),
            },
        }
    }
    match polecam::detect::Detector::load(&cfg.model_path(), &cfg.model, cfg.onnxruntime_library().as_deref()) {
        Ok(d) => {
            let f = if d.providers.fell_back() { warn } else { ok };
            out.push(ok(
                "model",
                format!(
                    "{} loads; input {:?}",
                    d.model_path.display(),
                    d.fixed_input.map_or("dynamic H/W".to_string(), |s| format!("{}x{}", s.0, s.1))
                ),
            ));
            out.push(f("execution provider", d.providers.summary()));
            // What the model's classes become: a site's own labels reach the CPM only as road
            // classes, and the privacy mask needs people and plated vehicles among them.
            match polecam::detect::Labels::for_model(&cfg.model, d.metadata_names.as_deref()) {
                Ok(l) => {
                    let mapped = l.ids_of(&v2x::road_class::RoadClass::ALL);
                    let kept = l.ids_of(&cfg.model.road_class_filter());
                    out.push(ok(
                        "labels",
                        format!(
                            "{} labels from {}; {} name road users, {} tracked: {}",
                            l.len(),
                            l.source,
                            mapped.len(),
                            kept.len(),
                            kept.iter().map(|(i, c)| format!("{} → {c}", l.name(*i))).collect::<Vec<_>>().join(", ")
                        ),
                    ));
                    if cfg.privacy == polecam::privacy::Privacy::Mask {
                        for gap in l.privacy_gaps() {
                            out.push(warn("privacy", format!("{gap} ([model.labels] / [model.road_classes])")));
                        }
                    }
                    if d.num_classes.is_some_and(|n| n != l.len()) {
                        out.push(bad(
                            "labels",
                            format!("the model has {} classes, its labels {}", d.num_classes.unwrap_or(0), l.len()),
                        ));
                    }
                }
                Err(e) => out.push(bad("labels", e)),
            }
        }
        Err(e) => out.push(bad("model / runtime", e.to_string())),
    }
    if let Some(url) = &cfg.obu.url {
        match v2x::link::parse_obu_url(url) {
            Ok(v2x::link::ObuUrl::Udp(a)) => match std::net::UdpSocket::bind(v2x::link::ephemeral_bind_for(a))
                .and_then(|s| s.connect(a))
            {
                Ok(()) => out.push(ok(
                    "OBU",
                    format!("{url} resolves to {a} and a socket connects (UDP cannot tell whether the OBU listens)"),
                )),
                Err(e) => out.push(bad("OBU", format!("{url}: {e}"))),
            },
            Ok(v2x::link::ObuUrl::Ethernet(iface)) => {
                // Opening the packet socket needs a runtime for its reactor registration.
                let opened = tokio::runtime::Builder::new_current_thread()
                    .enable_io()
                    .build()
                    .map_err(|e| e.to_string())
                    .and_then(|rt| {
                        rt.block_on(async {
                            v2x::ethernet::PacketSocket::open(&iface).map(|s| s.mac()).map_err(|e| e.to_string())
                        })
                    });
                match opened {
                    Ok(m) => {
                        out.push(ok("OBU", format!("{url}: raw GN frames from MAC {}", v2x::link::Peer::Ethernet(m))))
                    }
                    Err(e) => out.push(bad("OBU", e)),
                }
            }
            Err(e) => out.push(bad("OBU", format!("{url}: {e}"))),
        }
    } else {
        // The demo (and a bench set-up) give the OBU on the command line (`polecam run --obu`);
        // a unit in the field sets [obu] url. Worth a warning, not a failure.
        out.push(warn(
            "OBU",
            "no [obu] url: CPMs are built but not sent unless `polecam run --obu udp://HOST:PORT` names the OBU",
        ));
    }
    if let Some(url) = &cfg.mqtt.url {
        // A real CONNECT with the configured id, credentials and TLS: what the unit will do.
        // A broker that is not there now is a warning (the unit starts and keeps retrying: the
        // OBU path must not wait for the backend); one that answers and refuses is a fault.
        let topic = cfg.mqtt.topics().message(
            v2x::framing::MessageKind::Cpm,
            cfg.pole.lat_deg,
            cfg.pole.lon_deg,
            cfg.pole.station_id,
        );
        match cfg.mqtt.options(&format!("polecam-{}-check", cfg.pole.station_id), None, |p| cfg.resolve(p)) {
            Err(e) => out.push(bad("MQTT", e)),
            Ok(o) => match tokio::runtime::Builder::new_current_thread().enable_all().build() {
                Err(e) => out.push(bad("MQTT", e.to_string())),
                Ok(rt) => match rt.block_on(v2x::mqtt::probe_all(&o, std::time::Duration::from_secs(5))) {
                    Ok(broker) => out.push(ok("MQTT", format!("{url}: broker {broker} accepted the connection; CPMs go to {topic}"))),
                    Err(e) if e.transient => out.push(warn("MQTT", format!("{url}: broker unreachable now ({e}); the unit starts and keeps retrying, CPMs to {topic} wait in a bounded buffer"))),
                    Err(e) => out.push(bad("MQTT", format!("{url}: the broker refused: {e}"))),
                },
            },
        }
    }
    // TS 103 097: the ticket, its key and its chain to the trust store load and agree.
    match cfg.security.mode {
        v2x::security::SecurityMode::Off => {}
        mode => match (cfg.security.signer(|p| cfg.resolve(p)), cfg.security.verifier(|p| cfg.resolve(p))) {
            (Ok(signer), Ok(Some(v))) => out.push(ok(
                "security",
                format!(
                    "{mode:?}: {} trusted authorities{}",
                    v.trusted_authorities(),
                    signer.map_or(String::new(), |s| format!(
                        "; signing with ticket {}",
                        hex8(&s.certificate().digest())
                    ))
                ),
            )),
            (Err(e), _) | (_, Err(e)) => out.push(bad("security", e)),
            (Ok(_), Ok(None)) => out.push(bad("security", "no trust store")),
        },
    }
    if let Some(m) = &cfg.merge {
        match v2x::link::parse_udp_url(&m.url) {
            Ok(a) => out.push(ok("merge output", format!("gate on camera '{}' → {a}", m.camera))),
            Err(e) => out.push(bad("merge output", e)),
        }
    }
    out
}

#[derive(clap::Args)]
pub struct Args {
    #[arg(long)]
    config: std::path::PathBuf,
}

/// Prints one line per finding; fails when any check failed.
pub fn run(a: Args) -> anyhow::Result<()> {
    let findings = findings(&a.config);
    for f in &findings {
        println!(
            "{} {}: {}",
            if !f.ok {
                "FAIL"
            } else if f.warning {
                "warn"
            } else {
                "ok  "
            },
            f.what,
            f.detail
        );
    }
    let failed = findings.iter().filter(|f| !f.ok).count();
    if failed > 0 {
        return Err(anyhow::anyhow!("{failed} problem(s) in {}", a.config.display()));
    }
    Ok(())
}

/// A HashedId8 as 16 hex digits.
fn hex8(d: &[u8; 8]) -> String {
    d.iter().map(|b| format!("{b:02x}")).collect()
}
