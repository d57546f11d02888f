//! The README and docs/ stay true to the tree: every relative link in README.md, docs/*.md,
//! ARCHITECTURE.md, deploy/*.md, bench/README.md and models/README.md names a file or folder
//! that exists, and a `#fragment` names a heading of that page (GitHub's anchor rule:
//! lower case, punctuation dropped, spaces to hyphens). The README fits on a few screens.

use std::path::{Path, PathBuf};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn pages() -> Vec<PathBuf> {
    let r = repo();
    let mut pages =
        vec![r.join("README.md"), r.join("ARCHITECTURE.md"), r.join("bench/README.md"), r.join("models/README.md")];
    for dir in ["docs", "deploy"] {
        let mut md: Vec<PathBuf> = std::fs::read_dir(r.join(dir))
            .unwrap_or_else(|e| panic!("{dir}/: {e}"))
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "md"))
            .collect();
        md.sort();
        pages.extend(md);
    }
    pages
}

/// The link targets of a markdown text: `[text](target)`, outside code spans and fences.
fn links(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    let mut fenced = false;
    for (n, line) in text.lines().enumerate() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
            continue;
        }
        if fenced {
            continue;
        }
        // Drop code spans, whose brackets are not links.
        let mut plain = String::new();
        for (i, part) in line.split('`').enumerate() {
            if i % 2 == 0 {
                plain.push_str(part);
            }
        }
        let mut rest = plain.as_str();
        while let Some(i) = rest.find("](") {
            let after = &rest[i + 2..];
            let Some(end) = after.find(')') else { break };
            out.push((n + 1, after[..end].trim().to_string()));
            rest = &after[end..];
        }
    }
    out
}

/// GitHub's anchor of a heading.
fn anchor(heading: &str) -> String {
    heading
        .trim()
        .to_lowercase()
        .chars()
        .filter_map(|c| match c {
            ' ' => Some('-'),
            '-' | '_' => Some(c),
            c if c.is_alphanumeric() => Some(c),
            _ => None,
        })
        .collect()
}

fn anchors(text: &str) -> Vec<String> {
    let mut fenced = false;
    let mut out = Vec::new();
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
        } else if !fenced && line.starts_with('#') {
            out.push(anchor(line.trim_start_matches('#')));
        }
    }
    out
}

fn check_link(page: &Path, target: &str) -> Result<(), String> {
    if target.contains("://") || target.starts_with("mailto:") {
        return Ok(());
    }
    let (path, fragment) = match target.split_once('#') {
        Some((p, f)) => (p, Some(f)),
        None => (target, None),
    };
    let file = if path.is_empty() { page.to_path_buf() } else { page.parent().unwrap().join(path) };
    if !file.exists() {
        return Err(format!("{} does not exist", file.display()));
    }
    if let Some(f) = fragment {
        if file.extension().is_some_and(|x| x == "md") {
            let text = std::fs::read_to_string(&file).unwrap();
            if !anchors(&text).iter().any(|a| a == f) {
                return Err(format!("{} has no heading whose anchor is #{f}", file.display()));
            }
        }
    }
    Ok(())
}

#[test]
fn every_relative_link_resolves() {
    let mut broken = Vec::new();
    let mut count = 0;
    for page in pages() {
        let text = std::fs::read_to_string(&page).unwrap_or_else(|e| panic!("{}: {e}", page.display()));
        for (line, target) in links(&text) {
            count += 1;
            if let Err(why) = check_link(&page, &target) {
                broken.push(format!("{}:{line}: ({target}) {why}", page.display()));
            }
        }
    }
    assert!(count > 20, "only {count} links found: the link reader is broken");
    assert!(broken.is_empty(), "broken links:\n{}", broken.join("\n"));
}

#[test]
fn the_readme_fits_on_a_few_screens_and_links_every_page_of_docs() {
    let readme = std::fs::read_to_string(repo().join("README.md")).unwrap();
    let lines = readme.lines().count();
    assert!(lines <= 250, "README.md has {lines} lines: new material goes into its docs/ page");
    for page in std::fs::read_dir(repo().join("docs")).unwrap() {
        let name = page.unwrap().file_name().to_string_lossy().into_owned();
        if !name.ends_with(".md") {
            continue; // docs/img/: the pages' pictures
        }
        assert!(readme.contains(&format!("](docs/{name}")), "README.md does not link docs/{name}");
    }
    // The two commands of the brief.
    assert!(readme.contains("    bash scripts/demo.sh\n") && readme.contains("    bash scripts/test.sh\n"));
}

#[test]
fn the_link_reader_finds_broken_links_and_anchors() {
    let page = repo().join("README.md");
    assert!(check_link(&page, "docs/no-such-page.md").is_err());
    assert!(check_link(&page, "ARCHITECTURE.md#no-such-heading").is_err());
    assert!(check_link(&page, "ARCHITECTURE.md#the-crates").is_ok());
    assert_eq!(anchor(" Two commands"), "two-commands");
    assert_eq!(anchor(" The robot side: `moderator`"), "the-robot-side-moderator");
    assert_eq!(links("a [x](y.md) `[z](w)` [u](v#k)"), vec![(1, "y.md".into()), (1, "v#k".into())]);
}
