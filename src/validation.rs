//! Config problems, collected rather than thrown: each stage checks its own config section and
//! adds what is wrong here, so that a site sees every problem of a file in one go (`polecam
//! check`), each naming the key and the value at fault.

/// One problem with one config key.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    /// The full key, e.g. `camera[1].roi` or `model.confidence`.
    pub key: String,
    /// The value as written (or what was found there).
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

    pub fn is_empty(&self) -> bool {
        self.list.is_empty()
    }

    pub fn into_vec(self) -> Vec<Problem> {
        self.list
    }
}

/// A string value as TOML writes it, for messages.
pub fn quoted(s: &str) -> String {
    format!("\"{s}\"")
}

/// `#[serde(default = "crate::validation::default_true")]`.
pub fn default_true() -> bool {
    true
}
