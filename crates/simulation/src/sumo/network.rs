//! The SUMO network of a site, built from the robot's own map: the main road's centre line
//! (extended straight beyond its ends so that traffic arrives from beyond the camera's range),
//! both directions, and a side road from the robot's gate to the junction at the robot's
//! projection on the road. The junction is signal-controlled so that one network serves the
//! three ways of running the gate: the robot's gesture (main road always green, the side road
//! red on STOP, green on PASS), no robot (the side road yields by its own sight: minor green,
//! with the wall's visibility distance on its connections), and a fixed-time signal.
//!
//! Plain XML (SUMO documentation, "Networks/PlainXML") through `netconvert`, so that SUMO's
//! own junction logic, internal lanes and conflict areas are what the vehicles drive through.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{bail, Context};
use moderator::config::RobotConfig;

/// The main road reaches this far either side of the gate (m).
pub const MAIN_HALF_LENGTH_M: f64 = 700.0;
/// The side road's length up to the junction (m).
pub const SIDE_LENGTH_M: f64 = 120.0;
/// The junction's (and the signal's) SUMO id.
pub const JUNCTION: &str = "J";
pub const SIDE_IN: &str = "side_in";

/// The site in the robot's local East/North frame, as the network places it.
#[derive(Debug, Clone)]
pub struct Site {
    /// Arc length of the robot's projection on the (extended) road line, from the line's
    /// first point (the robot's own `along_m`).
    pub gate_along_m: f64,
    /// Main-road edges in the line's direction (along grows) and against it.
    pub forward_edges: [String; 2],
    pub backward_edges: [String; 2],
    pub net_file: PathBuf,
    /// The main road's speed limit (the robot's `fusion.speed_limit_kmh`), m/s.
    pub speed_limit_mps: f64,
    /// Signal link indices of the side road's connections and of the main road's.
    pub side_links: Vec<usize>,
    pub main_links: Vec<usize>,
    pub links: usize,
}

/// A point of the road line at arc length `s`, straight on beyond either end.
fn road_point(cfg: &RobotConfig, s: f64) -> anyhow::Result<(f64, f64)> {
    let road = cfg.road().map_err(|e| anyhow::anyhow!("{e}"))?;
    let len = road.length();
    let ends = |at: f64| {
        let (e, n) = road.point_at(at);
        let h = road.heading_at(at).to_radians();
        (e, n, h.sin(), h.cos())
    };
    Ok(if s < 0.0 {
        let (e, n, de, dn) = ends(0.0);
        (e + de * s, n + dn * s)
    } else if s > len {
        let (e, n, de, dn) = ends(len);
        (e + de * (s - len), n + dn * (s - len))
    } else {
        road.point_at(s)
    })
}

fn shape(cfg: &RobotConfig, from_s: f64, to_s: f64) -> anyhow::Result<String> {
    let n = (((to_s - from_s).abs() / 10.0).ceil() as usize).max(1);
    let mut out = String::new();
    for i in 0..=n {
        let s = from_s + (to_s - from_s) * i as f64 / n as f64;
        let (e, nn) = road_point(cfg, s)?;
        let _ = write!(out, "{}{e:.2},{nn:.2}", if i == 0 { "" } else { " " });
    }
    Ok(out)
}

/// Writes the plain-XML network of `cfg`'s site into `dir` and runs `netconvert` on it.
/// `visibility_m`: how far before the line a side-road driver sees the main road (the wall).
pub fn build(cfg: &RobotConfig, dir: &Path, visibility_m: f64) -> anyhow::Result<Site> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let road = cfg.road().map_err(|e| anyhow::anyhow!("{e}"))?;
    let gate = road.project(0.0, 0.0);
    let s0 = gate.along_m;
    let (je, jn) = road_point(cfg, s0)?;
    let (we, wn) = road_point(cfg, s0 - MAIN_HALF_LENGTH_M)?;
    let (ee, en) = road_point(cfg, s0 + MAIN_HALF_LENGTH_M)?;
    // The side road runs from the junction through the robot's place and on.
    let (dx, dy) = (-je, -jn);
    let d = dx.hypot(dy);
    if d < 1.0 {
        bail!("map.robot lies on the road line ({d:.2} m from it): the side road needs the robot beside the road");
    }
    let (se, sn) = (je + dx / d * SIDE_LENGTH_M, jn + dy / d * SIDE_LENGTH_M);
    let speed_mps = cfg.fusion.speed_limit_kmh / 3.6;
    let nodes = format!(
        "<nodes>\n  <node id=\"W\" x=\"{we:.2}\" y=\"{wn:.2}\" type=\"dead_end\"/>\n  <node id=\"{JUNCTION}\" x=\"{je:.2}\" y=\"{jn:.2}\" type=\"traffic_light\" tlType=\"static\"/>\n  <node id=\"E\" x=\"{ee:.2}\" y=\"{en:.2}\" type=\"dead_end\"/>\n  <node id=\"S\" x=\"{se:.2}\" y=\"{sn:.2}\" type=\"dead_end\"/>\n</nodes>\n"
    );
    let side_speed = 30.0 / 3.6;
    let edges = format!(
        "<edges>\n  <edge id=\"main_fw_in\" from=\"W\" to=\"{JUNCTION}\" priority=\"2\" numLanes=\"1\" speed=\"{speed_mps:.3}\" shape=\"{}\"/>\n  <edge id=\"main_fw_out\" from=\"{JUNCTION}\" to=\"E\" priority=\"2\" numLanes=\"1\" speed=\"{speed_mps:.3}\" shape=\"{}\"/>\n  <edge id=\"main_bw_in\" from=\"E\" to=\"{JUNCTION}\" priority=\"2\" numLanes=\"1\" speed=\"{speed_mps:.3}\" shape=\"{}\"/>\n  <edge id=\"main_bw_out\" from=\"{JUNCTION}\" to=\"W\" priority=\"2\" numLanes=\"1\" speed=\"{speed_mps:.3}\" shape=\"{}\"/>\n  <edge id=\"{SIDE_IN}\" from=\"S\" to=\"{JUNCTION}\" priority=\"1\" numLanes=\"1\" speed=\"{side_speed:.3}\"/>\n  <edge id=\"side_out\" from=\"{JUNCTION}\" to=\"S\" priority=\"1\" numLanes=\"1\" speed=\"{side_speed:.3}\"/>\n</edges>\n",
        shape(cfg, s0 - MAIN_HALF_LENGTH_M, s0)?,
        shape(cfg, s0, s0 + MAIN_HALF_LENGTH_M)?,
        shape(cfg, s0 + MAIN_HALF_LENGTH_M, s0)?,
        shape(cfg, s0, s0 - MAIN_HALF_LENGTH_M)?,
    );
    // The wall: a side-road driver sees the main road only from `visibility_m` before the line.
    let connections = format!(
        "<connections>\n  <connection from=\"main_fw_in\" to=\"main_fw_out\"/>\n  <connection from=\"main_bw_in\" to=\"main_bw_out\"/>\n  <connection from=\"{SIDE_IN}\" to=\"main_fw_out\" fromLane=\"0\" toLane=\"0\" visibility=\"{visibility_m:.1}\"/>\n  <connection from=\"{SIDE_IN}\" to=\"main_bw_out\" fromLane=\"0\" toLane=\"0\" visibility=\"{visibility_m:.1}\"/>\n</connections>\n"
    );
    let write = |name: &str, text: &str| -> anyhow::Result<PathBuf> {
        let p = dir.join(name);
        std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))?;
        Ok(p)
    };
    let (nod, edg, con) =
        (write("site.nod.xml", &nodes)?, write("site.edg.xml", &edges)?, write("site.con.xml", &connections)?);
    let net_file = dir.join("site.net.xml");
    let out = sumo_command("netconvert")
        .arg("--node-files")
        .arg(&nod)
        .arg("--edge-files")
        .arg(&edg)
        .arg("--connection-files")
        .arg(&con)
        .args([
            "--xml-validation",
            "never",
            "--offset.disable-normalization",
            "true",
            "--no-turnarounds",
            "true",
            "--no-warnings",
            "true",
            "-o",
        ])
        .arg(&net_file)
        .output()
        .context("running netconvert (Debian's `sumo` package; scripts/setup.sh installs it)")?;
    if !out.status.success() {
        bail!("netconvert failed on {}: {}", dir.display(), String::from_utf8_lossy(&out.stderr));
    }
    let net = std::fs::read_to_string(&net_file).with_context(|| format!("reading {}", net_file.display()))?;
    let (mut side_links, mut main_links, mut links) = (Vec::new(), Vec::new(), 0);
    for line in
        net.lines().filter(|l| l.trim_start().starts_with("<connection ") && attribute(l, "tl") == Some(JUNCTION))
    {
        let from = attribute(line, "from").unwrap_or_default();
        let index: usize = attribute(line, "linkIndex")
            .and_then(|v| v.parse().ok())
            .with_context(|| format!("{}: a signal connection without linkIndex: {line}", net_file.display()))?;
        links = links.max(index + 1);
        if from == SIDE_IN {
            side_links.push(index);
        } else {
            main_links.push(index);
        }
    }
    if side_links.is_empty() || main_links.is_empty() {
        bail!(
            "{}: netconvert gave the junction {} side and {} main signal links",
            net_file.display(),
            side_links.len(),
            main_links.len()
        );
    }
    Ok(Site {
        gate_along_m: s0,
        forward_edges: ["main_fw_in".into(), "main_fw_out".into()],
        backward_edges: ["main_bw_in".into(), "main_bw_out".into()],
        net_file,
        speed_limit_mps: speed_mps,
        side_links,
        main_links,
        links,
    })
}

/// A SUMO tool with `SUMO_HOME` set as Debian's `sumo` package sets it in /etc/profile.d (a
/// shell that did not read it, as CI's, has none): the one place that knows where SUMO lives;
/// an environment that sets `SUMO_HOME` (a site install, the PyPI wheel) points elsewhere.
/// The XML schemas are not installed with the binaries, so every call turns validation off
/// (`--xml-validation never`) rather than look them up on the web.
pub fn sumo_command(tool: &str) -> Command {
    let mut c = Command::new(tool);
    if std::env::var_os("SUMO_HOME").is_none() {
        c.env("SUMO_HOME", "/usr/share/sumo");
    }
    c
}

/// The value of attribute `name` in one XML element written on one line (SUMO writes its
/// network and outputs that way).
pub fn attribute<'a>(line: &'a str, name: &str) -> Option<&'a str> {
    let mut rest = line;
    while let Some(i) = rest.find(name) {
        let before_ok = i == 0 || rest.as_bytes()[i - 1].is_ascii_whitespace();
        let after = &rest[i + name.len()..];
        if before_ok && after.starts_with("=\"") {
            let v = &after[2..];
            return v.find('"').map(|end| &v[..end]);
        }
        rest = &rest[i + name.len()..];
    }
    None
}

#[cfg(test)]
mod tests {
    use super::attribute;

    #[test]
    fn attributes_of_one_line_elements() {
        let l = r#"    <connection from="side_in" to="main_fw_out" fromLane="0" toLane="0" tl="J" linkIndex="2" dir="r" state="o"/>"#;
        assert_eq!(attribute(l, "from"), Some("side_in"));
        assert_eq!(attribute(l, "linkIndex"), Some("2"));
        assert_eq!(attribute(l, "tl"), Some("J"));
        assert_eq!(attribute(l, "fromLane"), Some("0"));
        assert_eq!(attribute(l, "lane"), None);
    }
}
