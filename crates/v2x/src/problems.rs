//! Config problems, collected rather than thrown, for every config of the workspace (the
//! pole's, the robot's, and the sections this crate owns: `[mqtt]`, `[security]`): each section
//! checks itself and adds what is wrong to one [`Problems`] list, so that a site sees every
//! problem of a file in one go (`polecam check`, `moderator check`), each naming the key and
//! the value at fault.

use std::path::PathBuf;

mod keys;
pub use keys::{keys_missing_from, with_optional_keys};

/// One problem with one config key.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    /// The full key, e.g. `camera[1].roi` or `decision.tau_th_s`.
    pub key: String,
    /// The value as written (or what was found there; `absent` for a missing key).
    pub value: String,
    pub why: String,
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "key `{}` = {}: {}", self.key, self.value, self.why)
    }
}

#[derive(Debug, Default)]
pub struct Problems {
    list: Vec<Problem>,
}

impl Problems {
    pub fn push(&mut self, key: impl Into<String>, value: impl std::fmt::Display, why: impl Into<String>) {
        self.list.push(Problem { key: key.into(), value: value.to_string(), why: why.into() });
    }

    /// Adds the problem unless `ok`.
    pub fn require(&mut self, ok: bool, key: impl Into<String>, value: impl std::fmt::Display, why: impl Into<String>) {
        if !ok {
            self.push(key, value, why);
        }
    }

    /// Adds the problem of a check that returns why it failed.
    pub fn check(&mut self, result: Result<(), String>, key: impl Into<String>, value: impl std::fmt::Display) {
        if let Err(why) = result {
            self.push(key, value, why);
        }
    }

    pub fn is_empty(&self) -> bool {
        self.list.is_empty()
    }

    pub fn len(&self) -> usize {
        self.list.len()
    }

    pub fn iter(&self) -> impl Iterator<Item = &Problem> {
        self.list.iter()
    }

    pub fn into_vec(self) -> Vec<Problem> {
        self.list
    }

    /// `Ok(())` when nothing was found, else the whole list as a [`ConfigError`] of `path`.
    pub fn into_result(self, path: impl Into<PathBuf>) -> Result<(), ConfigError> {
        if self.list.is_empty() {
            Ok(())
        } else {
            Err(ConfigError::Invalid { path: path.into(), problems: self.list })
        }
    }
}

/// A string value as TOML writes it, for messages.
pub fn quoted(s: &str) -> String {
    format!("\"{s}\"")
}

/// Why a config file could not be used: unreadable, not TOML of the right shape, or values
/// that break its rules (all of them, not the first).
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("config {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("config {path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("config {path}: {}", list(.problems))]
    Invalid { path: PathBuf, problems: Vec<Problem> },
}

fn list(problems: &[Problem]) -> String {
    match problems {
        [one] => one.to_string(),
        many => {
            let lines: Vec<String> = many.iter().map(|p| format!("\n  {p}")).collect();
            format!("{} problems:{}", many.len(), lines.concat())
        }
    }
}

impl ConfigError {
    /// The individual problems (one per FAIL line of `check`).
    pub fn problems(&self) -> Vec<String> {
        match self {
            ConfigError::Invalid { problems, .. } => problems.iter().map(|p| p.to_string()).collect(),
            other => vec![other.to_string()],
        }
    }
}

/// A config file's text; an unreadable file is a [`ConfigError::Read`] naming it.
pub fn read_text(path: &std::path::Path) -> Result<String, ConfigError> {
    std::fs::read_to_string(path).map_err(|source| ConfigError::Read { path: path.to_owned(), source })
}

/// Parses a config's TOML text into its raw sections (`deny_unknown_fields` types); `path`
/// names the file in errors. The caller then checks it into one [`Problems`] list.
pub fn parse_toml<T: serde::de::DeserializeOwned>(text: &str, path: &std::path::Path) -> Result<T, ConfigError> {
    toml::from_str(text).map_err(|e| ConfigError::Parse { path: path.to_owned(), message: e.to_string() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_problem_is_kept_and_named() {
        let mut p = Problems::default();
        p.require(true, "a", 1, "never");
        p.require(false, "b.c", 2, "too small");
        p.check(Err("bad".into()), "d", quoted("x"));
        p.check(Ok(()), "e", 0);
        assert_eq!(p.len(), 2);
        let e = p.into_result("site.toml").unwrap_err();
        assert_eq!(e.problems(), vec!["key `b.c` = 2: too small".to_string(), "key `d` = \"x\": bad".to_string()]);
        assert!(e.to_string().starts_with("config site.toml: 2 problems:"), "{e}");
    }

    #[test]
    fn parse_errors_name_the_file() {
        #[derive(serde::Deserialize, Debug)]
        #[allow(dead_code)]
        struct S {
            x: u32,
        }
        let e = parse_toml::<S>("x = \"no\"", std::path::Path::new("/etc/robot.toml")).unwrap_err().to_string();
        assert!(e.contains("/etc/robot.toml") && e.contains('x'), "{e}");
    }
}
