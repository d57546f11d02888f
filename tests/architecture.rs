//! The house rules of ARCHITECTURE.md, read from ARCHITECTURE.md itself (no second copy of its
//! tables lives here):
//! - the crates table: every workspace member is in it, and each crate's `Cargo.toml` depends
//!   only on crates of lower floors; the robot side never reaches polecam, OpenCV or ONNX
//!   Runtime, directly or through another crate;
//! - each crate's floor table: a module imports only from floors below its own (`crate::X`
//!   paths and `use crate::{..}` groups, comments aside), so there is no import cycle and no
//!   stage reaches a later stage or a tool; every module has a floor and every floor names a
//!   module.
//!
//! A file's module is the longest path under `src/` that the table names (`src/emit/mod.rs`
//! and `src/emit/object_table.rs` are both `emit`; `src/telemetry/health.rs` is
//! `telemetry::health` where the table names that). `crate::Name` with a capital letter is an
//! item of the crate root and always allowed.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The cells of the markdown table rows between `heading` and the next heading.
fn table_rows(md: &str, heading: &str) -> Option<Vec<Vec<String>>> {
    let start = md.lines().position(|l| l.trim() == heading)?;
    let mut rows = Vec::new();
    for line in md.lines().skip(start + 1) {
        if line.starts_with('#') {
            break;
        }
        let l = line.trim();
        if !l.starts_with('|') || l.starts_with("|---") {
            continue;
        }
        rows.push(l.trim_matches('|').split('|').map(|c| c.trim().to_string()).collect());
    }
    // The first row is the header.
    Some(rows.into_iter().skip(1).collect())
}

/// The `code` spans of a cell.
fn code_spans(cell: &str) -> Vec<String> {
    cell.split('`').skip(1).step_by(2).map(str::to_string).collect()
}

struct CrateRow {
    name: String,
    path: PathBuf,
    floor: u32,
}

fn crates_table(md: &str) -> Vec<CrateRow> {
    table_rows(md, "## The crates")
        .expect("ARCHITECTURE.md has a `## The crates` table")
        .iter()
        .map(|r| CrateRow {
            name: code_spans(&r[0])[0].clone(),
            path: repo().join(&code_spans(&r[1])[0]),
            floor: r[2].parse().unwrap_or_else(|_| panic!("crates table: floor {:?} of {} is no number", r[2], r[0])),
        })
        .collect()
}

/// module path (`telemetry::health`) → floor, from `## NAME: the floors`.
fn floor_table(md: &str, name: &str) -> BTreeMap<String, u32> {
    let rows = table_rows(md, &format!("## {name}: the floors"))
        .unwrap_or_else(|| panic!("ARCHITECTURE.md has no `## {name}: the floors` table"));
    let mut out = BTreeMap::new();
    for r in rows {
        let floor: u32 = r[0].parse().unwrap_or_else(|_| panic!("{name}: floor {:?} is no number", r[0]));
        for m in code_spans(&r[1]) {
            assert!(out.insert(m.clone(), floor).is_none(), "{name}: module `{m}` has two floors");
        }
    }
    out
}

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

/// The paths a line refers to through `crate::` (each as its `::` segments).
fn crate_refs(line: &str) -> Vec<Vec<String>> {
    let ident = |s: &str| -> Vec<String> {
        // `a::b::{c, d}` → [a, b]; `a::B` → [a, B].
        let mut out = Vec::new();
        for seg in s.trim_start().split("::") {
            let id: String = seg.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
            let whole = id.len() == seg.len();
            if !id.is_empty() {
                out.push(id);
            }
            if !whole || out.is_empty() {
                break;
            }
        }
        out
    };
    let mut out = Vec::new();
    let mut rest = line;
    while let Some(i) = rest.find("crate::") {
        // `$crate::` (macros) is the same crate too.
        rest = &rest[i + "crate::".len()..];
        if let Some(group) = rest.strip_prefix('{') {
            // `use crate::{a::b, c, d::{e, f}}`: each top-level item.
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
            out.extend(items.iter().map(|i| ident(i)).filter(|p| !p.is_empty()));
        } else {
            let p = ident(rest);
            if !p.is_empty() {
                out.push(p);
            }
        }
    }
    out
}

/// The longest prefix of `segments` that the floor table names.
fn table_module(segments: &[String], floors: &BTreeMap<String, u32>) -> Option<String> {
    (1..=segments.len()).rev().map(|n| segments[..n].join("::")).find(|m| floors.contains_key(m))
}

/// module → the modules of its crate it imports (comments skipped); problems for files that
/// belong to no module of the table.
fn imports(src: &Path, floors: &BTreeMap<String, u32>) -> (BTreeMap<String, BTreeSet<String>>, Vec<String>) {
    let mut files = Vec::new();
    rust_files(src, &mut files);
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    let mut problems = Vec::new();
    for f in files {
        let rel = f.strip_prefix(src).unwrap();
        let mut segments: Vec<String> =
            rel.components().map(|c| c.as_os_str().to_string_lossy().trim_end_matches(".rs").to_string()).collect();
        if segments.last().is_some_and(|s| s == "mod") {
            segments.pop();
        }
        let text = std::fs::read_to_string(&f).unwrap();
        let refs: Vec<Vec<String>> = text
            .lines()
            .map(str::trim_start)
            .filter(|l| !l.starts_with("//"))
            .flat_map(|l| crate_refs(l.split(" //").next().unwrap_or(l)))
            .collect();
        let module = match table_module(&segments, floors) {
            Some(m) => m,
            None if segments == ["lib"] || segments == ["main"] => continue,
            None => {
                // A folder whose parts stand on their own floors: its mod.rs only declares them.
                let folder = segments.join("::");
                if floors.keys().any(|k| k.starts_with(&format!("{folder}::"))) && refs.is_empty() {
                    continue;
                }
                problems.push(format!("{}: module `{folder}` has no floor in ARCHITECTURE.md", f.display()));
                continue;
            }
        };
        let entry = graph.entry(module.clone()).or_default();
        for r in refs {
            if !r[0].chars().next().is_some_and(char::is_lowercase) || r[0] == "self" || r[0] == "super" {
                continue;
            }
            match table_module(&r, floors) {
                Some(d) if d == module => {}
                Some(d) => {
                    entry.insert(d);
                }
                None => problems.push(format!(
                    "{}: `crate::{}` is no module of ARCHITECTURE.md's table",
                    f.display(),
                    r.join("::")
                )),
            }
        }
    }
    (graph, problems)
}

fn check_floors(name: &str, src: &Path, floors: &BTreeMap<String, u32>) -> Vec<String> {
    let (graph, mut problems) = imports(src, floors);
    for (m, deps) in &graph {
        let fm = floors[m];
        for d in deps {
            let fd = floors[d];
            if fd >= fm {
                problems.push(format!(
                    "{name}: `{m}` (floor {fm}) imports `{d}` (floor {fd}): only lower floors may be imported"
                ));
            }
        }
    }
    for m in floors.keys() {
        if !graph.contains_key(m) {
            problems.push(format!("{name}: the floor table names `{m}`, which is no module"));
        }
    }
    problems
}

/// (normal dependencies, dev-dependencies) of a member, by package name.
fn manifest_deps(dir: &Path) -> (String, Vec<String>, Vec<String>) {
    let text = std::fs::read_to_string(dir.join("Cargo.toml")).unwrap();
    let t: toml::Table = text.parse().unwrap();
    let keys = |k: &str| {
        t.get(k).and_then(|v| v.as_table()).map(|d| d.keys().cloned().collect::<Vec<_>>()).unwrap_or_default()
    };
    let name = t["package"]["name"].as_str().unwrap().to_string();
    (name, keys("dependencies"), keys("dev-dependencies"))
}

#[test]
fn crates_depend_down_only_and_the_robot_side_never_on_the_pole() {
    let md = std::fs::read_to_string(repo().join("ARCHITECTURE.md")).unwrap();
    let crates = crates_table(&md);
    let floor: BTreeMap<&str, u32> = crates.iter().map(|c| (c.name.as_str(), c.floor)).collect();
    let mut problems = Vec::new();

    // Every workspace member is in the table, at the path the table says.
    let ws: toml::Table = std::fs::read_to_string(repo().join("Cargo.toml")).unwrap().parse().unwrap();
    let members: Vec<PathBuf> =
        ws["workspace"]["members"].as_array().unwrap().iter().map(|m| repo().join(m.as_str().unwrap())).collect();
    let mut deps: BTreeMap<String, (Vec<String>, Vec<String>)> = BTreeMap::new();
    for dir in &members {
        let (name, normal, dev) = manifest_deps(dir);
        match crates.iter().find(|c| c.name == name) {
            None => problems.push(format!(
                "workspace member `{name}` ({}) is not in ARCHITECTURE.md's crates table",
                dir.display()
            )),
            Some(c) if c.path.canonicalize().unwrap() != dir.canonicalize().unwrap() => {
                problems.push(format!("crate `{name}` lives at {}, the table says {}", dir.display(), c.path.display()))
            }
            _ => {}
        }
        deps.insert(name, (normal, dev));
    }
    for c in &crates {
        if !deps.contains_key(&c.name) {
            problems.push(format!("the crates table names `{}`, which is no workspace member", c.name));
        }
    }
    // Down only (normal dependencies; a dev-dependency may look up for its tests).
    for (name, (normal, _)) in &deps {
        for d in normal.iter().filter(|d| floor.contains_key(d.as_str())) {
            if floor[d.as_str()] >= floor[name.as_str()] {
                problems.push(format!(
                    "`{name}` (floor {}) depends on `{d}` (floor {})",
                    floor[name.as_str()],
                    floor[d.as_str()]
                ));
            }
        }
    }
    // The robot side, with everything it pulls in from the workspace.
    for robot in ["moderator", "simulation", "moderator-cli"] {
        let mut seen = BTreeSet::new();
        let mut todo = vec![robot.to_string()];
        while let Some(c) = todo.pop() {
            if !seen.insert(c.clone()) {
                continue;
            }
            if let Some((normal, dev)) = deps.get(&c) {
                let all = normal.iter().chain(if c == robot { dev.iter() } else { [].iter() });
                todo.extend(all.cloned());
            }
        }
        for forbidden in ["polecam", "calibration", "opencv", "ort"] {
            if seen.contains(forbidden) {
                problems.push(format!("the robot side's `{robot}` reaches `{forbidden}`"));
            }
        }
    }
    assert!(problems.is_empty(), "{} crate problems:\n{}", problems.len(), problems.join("\n"));
}

#[test]
fn modules_import_only_lower_floors() {
    let md = std::fs::read_to_string(repo().join("ARCHITECTURE.md")).unwrap();
    let mut problems = Vec::new();
    for c in crates_table(&md) {
        problems.extend(check_floors(&c.name, &c.path.join("src"), &floor_table(&md, &c.name)));
    }
    assert!(problems.is_empty(), "{} layering problems:\n{}", problems.len(), problems.join("\n"));
}

#[test]
fn the_scanner_sees_known_imports_and_reports_a_violation() {
    let md = std::fs::read_to_string(repo().join("ARCHITECTURE.md")).unwrap();
    let src = repo().join("crates/polecam/src");
    let mut floors = floor_table(&md, "polecam");
    let (g, _) = imports(&src, &floors);
    for (from, to) in [
        ("pipeline", "emit"),
        ("config", "geometry"),
        ("detect", "roi"),
        ("telemetry::health", "capture"),
        ("telemetry::live", "telemetry::health"),
    ] {
        assert!(g[from].contains(to), "{from} → {to} not seen: {:?}", g[from]);
    }
    // Pretend detect stood on the floor of roi, which it imports.
    *floors.get_mut("detect").unwrap() = floors["roi"];
    let p = check_floors("polecam", &src, &floors);
    assert!(p.iter().any(|l| l.contains("`detect` (floor 3) imports `roi` (floor 3)")), "{p:?}");
}

#[test]
fn the_scanner_reads_use_groups_and_paths() {
    let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    assert_eq!(crate_refs("use crate::{a::b, c, d::{e, f}};"), vec![s(&["a", "b"]), s(&["c"]), s(&["d"])]);
    assert_eq!(
        crate_refs("let x = crate::geometry::Projector::new(crate::types::X);"),
        vec![s(&["geometry", "Projector", "new"]), s(&["types", "X"])]
    );
    assert_eq!(crate_refs("use crate::GeoPosition;"), vec![s(&["GeoPosition"])]);
    assert!(crate_refs("no paths here").is_empty());
    let floors: BTreeMap<String, u32> = [("telemetry::health".to_string(), 8), ("emit".to_string(), 7)].into();
    assert_eq!(table_module(&s(&["telemetry", "health", "Health"]), &floors).as_deref(), Some("telemetry::health"));
    assert_eq!(table_module(&s(&["emit", "object_table"]), &floors).as_deref(), Some("emit"));
    assert_eq!(table_module(&s(&["telemetry", "samples"]), &floors), None);
}
