//! The house rule of ARCHITECTURE.md, checked over the source: in each crate a module imports
//! only from floors below its own (`crate::X` paths, `use crate::{..}` groups, doc comments
//! aside), so there is no import cycle and no stage reaches a later stage or a tool; and the
//! crates depend one way only (v2x ← moderator, v2x ← polecam; the robot side never on polecam).
//!
//! A file's module is its first path component under `src/` (`src/emit/mod.rs` and
//! `src/emit/object_table.rs` are both `emit`); `crate::Name` with a capital letter is an item
//! of the crate root (`v2x::GeoPosition`) and always allowed.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// (module, floor) per crate, lowest floor first. Keep in step with ARCHITECTURE.md.
const POLECAM: &[(&str, u32)] = &[
    ("assets", 0),
    ("validation", 0),
    ("types", 1),
    ("queue", 1),
    ("telemetry", 1),
    ("capture", 2),
    ("roi", 3),
    ("detect", 4),
    ("track", 5),
    ("geometry", 6),
    ("emit", 7),
    ("output", 7),
    ("merge", 7),
    ("health", 8),
    ("config", 9),
    ("live", 9),
    ("pipeline", 10),
    ("commands", 11),
];

const V2X: &[(&str, u32)] = &[
    ("units", 0),
    ("geo", 0),
    ("merge", 0),
    ("guard", 0),
    ("tile", 0),
    ("position", 1),
    ("security", 1),
    ("framing", 2),
    ("cam", 3),
    ("cpm", 3),
    ("pcap", 3),
    ("mqtt", 3),
    ("denm", 4),
    ("ethernet", 4),
    ("message", 5),
    ("link", 6),
];

const MODERATOR: &[(&str, u32)] = &[
    ("geo", 0),
    ("beacon", 0),
    ("repeater", 0),
    ("merge", 0),
    ("pose", 0),
    ("world", 1),
    ("decision", 2),
    ("gesture", 3),
    ("log", 3),
    ("ros", 4),
    ("config", 5),
    ("telemetry", 5),
    ("moderation", 6),
    ("broker", 6),
    ("runner", 7),
    ("harness", 7),
    ("kpi", 8),
    ("simulate", 9),
    ("campaign", 9),
];

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The module names a line refers to through `crate::`.
fn crate_refs(line: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = line;
    while let Some(i) = rest.find("crate::") {
        // `polecam::crate::` cannot occur; but `$crate::` (macros) is the same crate too.
        rest = &rest[i + "crate::".len()..];
        if let Some(group) = rest.strip_prefix('{') {
            // `use crate::{a::b, c, d::{e, f}}`: the leading identifier of each top-level item.
            let mut depth = 0;
            let mut items = vec![String::new()];
            for ch in group.chars() {
                match ch {
                    '}' if depth == 0 => break,
                    ',' if depth == 0 => items.push(String::new()),
                    '{' => depth += 1,
                    '}' => depth -= 1,
                    c if depth == 0 => items.last_mut().expect("one item").push(c),
                    _ => {}
                }
            }
            for item in items {
                let ident: String = item.trim_start().chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
                if !ident.is_empty() {
                    out.push(ident);
                }
            }
        } else {
            let ident: String = rest.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
            if !ident.is_empty() {
                out.push(ident);
            }
        }
    }
    out
}

/// module → the modules of its crate it imports (doc and line comments skipped).
fn imports(src: &Path) -> BTreeMap<String, BTreeSet<String>> {
    let mut files = Vec::new();
    rust_files(src, &mut files);
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for f in files {
        let rel = f.strip_prefix(src).unwrap();
        let first = rel.components().next().unwrap().as_os_str().to_string_lossy().to_string();
        let module = first.trim_end_matches(".rs").to_string();
        if module == "lib" || module == "main" {
            continue;
        }
        let text = std::fs::read_to_string(&f).unwrap();
        let entry = graph.entry(module.clone()).or_default();
        for line in text.lines() {
            let code = line.trim_start();
            if code.starts_with("//") {
                continue;
            }
            let code = code.split(" //").next().unwrap_or(code);
            for r in crate_refs(code) {
                let lower = r.chars().next().is_some_and(|c| c.is_lowercase());
                if lower && r != module && r != "self" && r != "super" {
                    entry.insert(r);
                }
            }
        }
    }
    graph
}

fn check_floors(name: &str, src: &Path, floors: &[(&str, u32)]) -> Vec<String> {
    let floor: BTreeMap<&str, u32> = floors.iter().copied().collect();
    let graph = imports(src);
    let mut problems = Vec::new();
    for (m, deps) in &graph {
        let Some(&fm) = floor.get(m.as_str()) else {
            problems.push(format!("{name}: module `{m}` has no floor in tests/architecture.rs (and ARCHITECTURE.md)"));
            continue;
        };
        for d in deps {
            match floor.get(d.as_str()) {
                Some(&fd) if fd < fm => {}
                Some(&fd) => problems.push(format!("{name}: `{m}` (floor {fm}) imports `{d}` (floor {fd}): only lower floors may be imported")),
                None => problems.push(format!("{name}: `{m}` imports `{d}`, which has no floor")),
            }
        }
    }
    for (m, _) in floors {
        if !graph.contains_key(*m) {
            problems.push(format!("{name}: the floor table names `{m}`, which is no module"));
        }
    }
    problems
}

/// Lines of `src` (below `dir`) that name another crate as a path.
fn foreign_crate_refs(dir: &Path, forbidden: &[&str]) -> Vec<String> {
    let mut files = Vec::new();
    rust_files(dir, &mut files);
    let mut out = Vec::new();
    for f in files {
        for (i, line) in std::fs::read_to_string(&f).unwrap().lines().enumerate() {
            for c in forbidden {
                if !line.trim_start().starts_with("//") && (line.contains(&format!("{c}::")) || line.contains(&format!("use {c};"))) {
                    out.push(format!("{}:{}: names crate `{c}`", f.display(), i + 1));
                }
            }
        }
    }
    out
}

#[test]
fn modules_import_only_lower_floors_and_crates_depend_one_way() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut problems = Vec::new();
    problems.extend(check_floors("polecam", &repo.join("src"), POLECAM));
    problems.extend(check_floors("v2x", &repo.join("crates/v2x/src"), V2X));
    problems.extend(check_floors("moderator", &repo.join("crates/moderator/src"), MODERATOR));
    problems.extend(foreign_crate_refs(&repo.join("crates/v2x/src"), &["polecam", "moderator"]));
    problems.extend(foreign_crate_refs(&repo.join("crates/moderator/src"), &["polecam", "opencv", "ort"]));
    problems.extend(foreign_crate_refs(&repo.join("src"), &["moderator"]));
    assert!(problems.is_empty(), "{} layering problems:\n{}", problems.len(), problems.join("\n"));
}

#[test]
fn the_scanner_sees_known_imports() {
    let g = imports(&Path::new(env!("CARGO_MANIFEST_DIR")).join("src"));
    for (from, to) in [("pipeline", "emit"), ("config", "geometry"), ("commands", "pipeline"), ("detect", "roi"), ("health", "capture")] {
        assert!(g[from].contains(to), "{from} → {to} not seen: {:?}", g[from]);
    }
    // A violation is reported: pretend detect stood on the floor of roi, which it imports.
    let mut floors = POLECAM.to_vec();
    floors.iter_mut().find(|(m, _)| *m == "detect").unwrap().1 = 3;
    let p = check_floors("polecam", &Path::new(env!("CARGO_MANIFEST_DIR")).join("src"), &floors);
    assert!(p.iter().any(|l| l.contains("`detect` (floor 3) imports `roi` (floor 3)")), "{p:?}");
}

#[test]
fn the_scanner_reads_use_groups_and_paths() {
    assert_eq!(crate_refs("use crate::{a::b, c, d::{e, f}};"), vec!["a", "c", "d"]);
    assert_eq!(crate_refs("let x = crate::geometry::Projector::new(crate::types::X);"), vec!["geometry", "types"]);
    assert_eq!(crate_refs("use crate::GeoPosition;"), vec!["GeoPosition"]);
    assert!(crate_refs("no paths here").is_empty());
}
