//! Which keys the code knows that a config text does not write: the reference configs' drift
//! check (`configs/reference-*.toml`, tests `reference_configs`).
//!
//! How: the config's own `Deserialize` is run over the text through [`Recorder`], a serde
//! deserializer over a parsed `toml::Value`. Serde's derive hands every struct's *complete*
//! field list to `deserialize_struct`, so at each table the recorder sees every key the code
//! declares and can name those the text lacks — a key added to a config struct without the
//! reference fails the check, with no second list of keys to keep in step. Structs reached
//! only through an untagged enum are buffered by serde and not seen (their keys are values of
//! one alternative, e.g. `far_field = { x, y, width, height }`).

use std::cell::RefCell;

use serde::de::{self, DeserializeOwned, IntoDeserializer, Visitor};
use toml::Value;

/// A reference config with its optional keys uncommented: the lines `# key = value` and
/// `# [table]` lose their `# `. Prose comments never take that form, and `##` lines (another
/// form of the key above, e.g. a second source kind) stay comments. The convention of
/// `configs/reference-*.toml`.
pub fn with_optional_keys(text: &str) -> String {
    text.lines()
        .map(|l| match l.strip_prefix("# ").or_else(|| l.strip_prefix('#')) {
            Some(rest) if !l.starts_with("##") && is_key_line(rest) => rest,
            _ => l,
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// `key = value` (a bare key of letters, digits, `_`, `-` and dots, or a quoted one) or a
/// table header.
fn is_key_line(s: &str) -> bool {
    let s = s.trim_end();
    if s.starts_with('[') {
        let name = s.trim_matches(|c| c == '[' || c == ']');
        return s.ends_with(']')
            && !name.is_empty()
            && name.chars().all(|c| c.is_ascii_alphanumeric() || "_.\"- ".contains(c));
    }
    let Some((k, v)) = s.split_once(" = ") else { return false };
    let bare = !k.is_empty() && k.chars().all(|c| c.is_ascii_alphanumeric() || "_.-".contains(c));
    let quoted = k.len() > 2 && k.starts_with('"') && k.ends_with('"') && !k[1..k.len() - 1].contains('"');
    !v.is_empty() && (bare || quoted)
}

/// The keys (`camera[0].hfov_deg`, `decision.tau_th_s`) that `T` declares and `text` does not
/// write, sorted. An error when `text` is not TOML or not a `T` (an unknown key where `T`
/// refuses them, a wrong type).
pub fn keys_missing_from<T: DeserializeOwned>(text: &str) -> Result<Vec<String>, String> {
    let value: Value = toml::from_str(text).map_err(|e| e.to_string())?;
    let missing = RefCell::new(Vec::new());
    T::deserialize(Recorder { value: &value, path: String::new(), missing: &missing }).map_err(|e| e.0)?;
    let mut out = missing.into_inner();
    out.sort();
    out.dedup();
    Ok(out)
}

#[derive(Debug)]
pub struct RecorderError(String);

impl std::fmt::Display for RecorderError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}
impl std::error::Error for RecorderError {}
impl de::Error for RecorderError {
    fn custom<M: std::fmt::Display>(msg: M) -> Self {
        RecorderError(msg.to_string())
    }
}

/// A deserializer over one TOML value at `path` that records the declared keys it lacks.
pub struct Recorder<'a> {
    value: &'a Value,
    path: String,
    missing: &'a RefCell<Vec<String>>,
}

impl<'a> Recorder<'a> {
    fn at(&self, value: &'a Value, key: &str) -> Recorder<'a> {
        let path = if self.path.is_empty() { key.to_string() } else { format!("{}.{key}", self.path) };
        Recorder { value, path, missing: self.missing }
    }
    fn err(&self, why: impl std::fmt::Display) -> RecorderError {
        RecorderError(format!("key `{}`: {why}", if self.path.is_empty() { "(top)" } else { &self.path }))
    }
}

impl<'de, 'a> de::Deserializer<'de> for Recorder<'a> {
    type Error = RecorderError;

    fn deserialize_any<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Self::Error> {
        match self.value {
            Value::String(s) => visitor.visit_str(s),
            Value::Integer(i) => visitor.visit_i64(*i),
            Value::Float(f) => visitor.visit_f64(*f),
            Value::Boolean(b) => visitor.visit_bool(*b),
            Value::Datetime(d) => visitor.visit_string(d.to_string()),
            Value::Array(items) => visitor.visit_seq(Items { items: items.iter().enumerate(), of: &self }),
            Value::Table(t) => visitor.visit_map(Entries { entries: t.iter(), pending: None, of: &self }),
        }
    }

    fn deserialize_option<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Self::Error> {
        // A key that is written is never TOML's absent value.
        visitor.visit_some(self)
    }

    fn deserialize_newtype_struct<V: Visitor<'de>>(self, _: &'static str, visitor: V) -> Result<V::Value, Self::Error> {
        visitor.visit_newtype_struct(self)
    }

    fn deserialize_struct<V: Visitor<'de>>(
        self,
        _: &'static str,
        fields: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, Self::Error> {
        if let Value::Table(t) = self.value {
            let prefix = if self.path.is_empty() { String::new() } else { format!("{}.", self.path) };
            self.missing
                .borrow_mut()
                .extend(fields.iter().filter(|f| !t.contains_key(**f)).map(|f| format!("{prefix}{f}")));
        }
        self.deserialize_any(visitor)
    }

    fn deserialize_enum<V: Visitor<'de>>(
        self,
        _: &'static str,
        _: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, Self::Error> {
        match self.value {
            Value::String(s) => visitor.visit_enum(s.as_str().into_deserializer()),
            Value::Table(t) if t.len() == 1 => {
                let (k, v) = t.iter().next().expect("one entry");
                visitor.visit_enum(Variant { name: k, value: self.at(v, k) })
            }
            _ => Err(self.err("expected a string or a table of one key (an enum)")),
        }
    }

    fn deserialize_ignored_any<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Self::Error> {
        visitor.visit_unit()
    }

    serde::forward_to_deserialize_any! {
        bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string bytes byte_buf unit
        unit_struct seq tuple tuple_struct map identifier
    }
}

struct Items<'r, 'a, I> {
    items: I,
    of: &'r Recorder<'a>,
}

impl<'de, 'r, 'a, I: Iterator<Item = (usize, &'a Value)>> de::SeqAccess<'de> for Items<'r, 'a, I> {
    type Error = RecorderError;
    fn next_element_seed<S: de::DeserializeSeed<'de>>(&mut self, seed: S) -> Result<Option<S::Value>, Self::Error> {
        match self.items.next() {
            Some((i, v)) => {
                let path = format!("{}[{i}]", self.of.path);
                seed.deserialize(Recorder { value: v, path, missing: self.of.missing }).map(Some)
            }
            None => Ok(None),
        }
    }
}

struct Entries<'r, 'a, I> {
    entries: I,
    pending: Option<(&'a String, &'a Value)>,
    of: &'r Recorder<'a>,
}

impl<'de, 'r, 'a, I: Iterator<Item = (&'a String, &'a Value)>> de::MapAccess<'de> for Entries<'r, 'a, I> {
    type Error = RecorderError;
    fn next_key_seed<K: de::DeserializeSeed<'de>>(&mut self, seed: K) -> Result<Option<K::Value>, Self::Error> {
        match self.entries.next() {
            Some((k, v)) => {
                self.pending = Some((k, v));
                let key: de::value::StrDeserializer<'_, RecorderError> = k.as_str().into_deserializer();
                seed.deserialize(key).map(Some).map_err(|e| self.of.at(v, k).err(e))
            }
            None => Ok(None),
        }
    }
    fn next_value_seed<S: de::DeserializeSeed<'de>>(&mut self, seed: S) -> Result<S::Value, Self::Error> {
        let (k, v) = self.pending.take().ok_or_else(|| self.of.err("a value without its key"))?;
        // The innermost key names the error; the tables around it do not again.
        seed.deserialize(self.of.at(v, k))
            .map_err(|e| if e.0.starts_with("key `") { e } else { self.of.at(v, k).err(e) })
    }
}

struct Variant<'a> {
    name: &'a str,
    value: Recorder<'a>,
}

impl<'de, 'a> de::EnumAccess<'de> for Variant<'a> {
    type Error = RecorderError;
    type Variant = Recorder<'a>;
    fn variant_seed<S: de::DeserializeSeed<'de>>(self, seed: S) -> Result<(S::Value, Self::Variant), Self::Error> {
        let name: de::value::StrDeserializer<'_, RecorderError> = self.name.into_deserializer();
        Ok((seed.deserialize(name)?, self.value))
    }
}

impl<'de, 'a> de::VariantAccess<'de> for Recorder<'a> {
    type Error = RecorderError;
    fn unit_variant(self) -> Result<(), Self::Error> {
        Ok(())
    }
    fn newtype_variant_seed<S: de::DeserializeSeed<'de>>(self, seed: S) -> Result<S::Value, Self::Error> {
        seed.deserialize(self)
    }
    fn tuple_variant<V: Visitor<'de>>(self, _: usize, visitor: V) -> Result<V::Value, Self::Error> {
        de::Deserializer::deserialize_seq(self, visitor)
    }
    fn struct_variant<V: Visitor<'de>>(
        self,
        fields: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, Self::Error> {
        de::Deserializer::deserialize_struct(self, "", fields, visitor)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(serde::Deserialize, Debug)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Site {
        station_id: u32,
        #[serde(default)]
        decision: Decision,
        #[serde(default)]
        camera: Vec<Camera>,
        #[serde(default)]
        source: Option<Source>,
    }
    #[derive(serde::Deserialize, Debug, Default)]
    #[serde(deny_unknown_fields, default)]
    #[allow(dead_code)]
    struct Decision {
        tau_s: f64,
        hold_s: f64,
        cycle_ms: u64,
    }
    #[derive(serde::Deserialize, Debug)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Camera {
        name: String,
        #[serde(default)]
        fov_deg: Option<f64>,
    }
    #[derive(serde::Deserialize, Debug)]
    #[serde(rename_all = "snake_case")]
    #[allow(dead_code)]
    enum Source {
        File {
            path: String,
            #[serde(default)]
            looped: bool,
        },
        Test,
    }

    #[test]
    fn names_every_declared_key_the_text_lacks() {
        let text =
            "station_id = 1\n[decision]\ntau_s = 5\n[[camera]]\nname = \"l\"\n[[camera]]\nname = \"r\"\nfov_deg = 90\n\
                    [source.file]\npath = \"x\"\n";
        assert_eq!(
            keys_missing_from::<Site>(text).unwrap(),
            ["camera[0].fov_deg", "decision.cycle_ms", "decision.hold_s", "source.file.looped"]
        );
        // An absent section names itself, not its keys; a unit variant has none.
        assert_eq!(keys_missing_from::<Site>("station_id = 1\nsource = \"test\"").unwrap(), ["camera", "decision"]);
    }

    #[test]
    fn only_key_and_table_lines_are_uncommented() {
        assert!(is_key_line("rate_hz = 5.0") && is_key_line("[mqtt]") && is_key_line("[[camera]]"));
        assert!(is_key_line("\"push bike\" = \"bicycle\"") && is_key_line("0 = \"person\""));
        assert!(!is_key_line("The pole's position (WGS84), surveyed: required.") && !is_key_line("see [the docs]"));
        assert!(!is_key_line("With far_field = \"auto\": the budget"));
        assert_eq!(
            with_optional_keys("# a = 1\n## b = 2\n# A sentence.\n#[t]\nc = 3"),
            "a = 1\n## b = 2\n# A sentence.\n[t]\nc = 3"
        );
    }

    #[test]
    fn unknown_keys_and_wrong_types_are_errors() {
        let e = keys_missing_from::<Site>("station_id = 1\n[decision]\ntau = 5\n").unwrap_err();
        assert!(e.contains("tau") && e.contains("decision"), "{e}");
        let e = keys_missing_from::<Site>("station_id = \"one\"").unwrap_err();
        assert!(e.contains("station_id"), "{e}");
    }
}
