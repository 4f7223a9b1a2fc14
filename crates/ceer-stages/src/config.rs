//! One source of defaults per config.
//!
//! Every layered config ([`Layered`]) starts from its built-in default TOML — for Stage 1 the
//! committed `experiments/stage1/default.toml`, embedded at build time — then merges a
//! `--config FILE` over it (TOML table merge: tables merge key by key, values and arrays are
//! replaced), then every `--set key=value` (dotted key, value parsed as TOML, else taken as a
//! string). A key that the default does not have, a value of another type, or a value out of its
//! range is an error naming the dotted key. The effective config is what `config show` prints and
//! what a run writes as its `config.toml` ([`to_toml`]).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::Serialize;
use serde::de::DeserializeOwned;
use toml::{Table, Value};

/// A config loaded as default ← file ← `--set` layers.
pub trait Layered: Serialize + DeserializeOwned {
    /// Name in messages (`stage1`).
    const NAME: &'static str;
    /// Dotted keys that [`Layered::derive`] overwrites, each with the key it is copied from.
    const DERIVED: &'static [(&'static str, &'static str)] = &[];
    /// The built-in default as TOML text, with every key present.
    fn default_toml() -> Result<String>;
    /// Fills the keys copied from others (see [`Layered::DERIVED`]).
    fn derive(&mut self) {}
    /// Checks every value against its range; the error names the dotted key.
    fn validate(&self) -> Result<()>;
}

/// The effective config: the default, `file` merged over it, then `sets`; validated.
pub fn load<T: Layered>(file: Option<&Path>, sets: &[String]) -> Result<T> {
    let text = T::default_toml()?;
    let mut table: Table = toml::from_str(&text)
        .with_context(|| format!("the built-in {} default is not valid TOML", T::NAME))?;
    let mut cfg = settle::<T>(&mut table, None)
        .with_context(|| format!("the built-in {} default", T::NAME))?;
    if let Some(path) = file {
        let layer = read_table(path)?;
        merge(&mut table, layer, "").with_context(|| format!("in {}", path.display()))?;
        cfg = settle::<T>(&mut table, None).with_context(|| format!("in {}", path.display()))?;
    }
    if !sets.is_empty() {
        let layer = set_layer(sets)?;
        merge(&mut table, layer.clone(), "").context("in --set")?;
        cfg = settle::<T>(&mut table, Some(&layer)).context("in --set")?;
    }
    cfg.validate()?;
    Ok(cfg)
}

/// `cfg` with `sets` merged over it (for configs whose default is built in code, such as the
/// PPO benchmark tasks'); the caller validates the result.
pub fn with_overrides<T: Serialize + DeserializeOwned>(cfg: T, sets: &[String]) -> Result<T> {
    if sets.is_empty() {
        return Ok(cfg);
    }
    let Value::Table(mut table) = Value::try_from(&cfg).context("serialising the config")? else {
        bail!("the config does not serialise to a TOML table");
    };
    merge(&mut table, set_layer(sets)?, "").context("in --set")?;
    serde_path_to_error::deserialize(Value::Table(table))
        .map_err(|e| anyhow::anyhow!("in --set: `{}`: {}", e.path(), e.inner().message()))
}

/// The `--set` overrides as one table (the last value of a key wins).
fn set_layer(sets: &[String]) -> Result<Table> {
    let mut layer = Table::new();
    for set in sets {
        let (key, value) = parse_set(set)?;
        insert_dotted(&mut layer, &key, value).with_context(|| format!("--set {set}"))?;
    }
    Ok(layer)
}

/// The TOML text of an effective config (what `config show` prints and a run records).
pub fn to_toml<T: Serialize>(cfg: &T) -> Result<String> {
    toml::to_string(cfg).context("serialising the config")
}

fn read_table(path: &Path) -> Result<Table> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

/// Deserialises `table`, fills the derived keys and writes the result back into `table` (so the
/// next layer merges over a consistent config). A derived key that `strict` sets to another value
/// than the one copied into it is an error: the user's value would be silently replaced.
fn settle<T: Layered>(table: &mut Table, strict: Option<&Table>) -> Result<T> {
    let mut cfg: T = serde_path_to_error::deserialize(Value::Table(table.clone()))
        .map_err(|e| anyhow::anyhow!("`{}`: {}", e.path(), e.inner().message()))?;
    cfg.derive();
    let derived = Table::try_from(&cfg).context("serialising the config")?;
    if let Some(layer) = strict {
        for key in leaf_keys(layer, "") {
            let Some((_, source)) = T::DERIVED
                .iter()
                .find(|(d, _)| key == *d || key.starts_with(&format!("{d}.")))
            else {
                continue;
            };
            let (given, copied) = (get_dotted(table, &key), get_dotted(&derived, &key));
            if given != copied {
                bail!(
                    "`{key}` is copied from `{source}` (here {}); set `{source}` instead",
                    copied.map_or("nothing".into(), Value::to_string)
                );
            }
        }
    }
    *table = derived;
    Ok(cfg)
}

/// Merges `layer` into `base`; keys must exist in `base` with a value of the same type.
fn merge(base: &mut Table, layer: Table, prefix: &str) -> Result<()> {
    for (key, value) in layer {
        let path = if prefix.is_empty() {
            key.clone()
        } else {
            format!("{prefix}.{key}")
        };
        let Some(slot) = base.get_mut(&key) else {
            let known: Vec<&str> = base.keys().map(String::as_str).collect();
            bail!("unknown key `{path}` (known here: {})", known.join(", "));
        };
        match (slot, value) {
            (Value::Table(b), Value::Table(l)) => merge(b, l, &path)?,
            (slot @ Value::Float(_), Value::Integer(i)) => *slot = Value::Float(i as f64),
            (slot, value) if kind(slot) == kind(&value) => *slot = value,
            (slot, value) => bail!(
                "`{path}` must be {} (default {slot}), got {} {value}",
                kind(slot),
                kind(&value)
            ),
        }
    }
    Ok(())
}

/// The TOML type of a value, as an English noun phrase.
fn kind(v: &Value) -> &'static str {
    match v {
        Value::String(_) => "a string",
        Value::Integer(_) => "an integer",
        Value::Float(_) => "a number",
        Value::Boolean(_) => "a boolean",
        Value::Datetime(_) => "a date",
        Value::Array(_) => "an array",
        Value::Table(_) => "a table",
    }
}

/// `key=value` → the dotted key and its value (TOML, or a bare string such as `5kp`).
fn parse_set(set: &str) -> Result<(String, Value)> {
    let Some((key, raw)) = set.split_once('=') else {
        bail!("--set {set}: expected KEY=VALUE (e.g. env.num_envs=64)");
    };
    let key = key.trim();
    if key.is_empty() || key.split('.').any(|part| part.trim().is_empty()) {
        bail!("--set {set}: `{key}` is not a dotted key (e.g. env.num_envs)");
    }
    let raw = raw.trim();
    let value = match toml::from_str::<Table>(&format!("value = {raw}")) {
        Ok(mut t) => t.remove("value").context("parsed value")?,
        Err(_) if !raw.is_empty() && !raw.contains(['[', ']', '{', '}', '"', '\'', '=']) => {
            Value::String(raw.to_string())
        }
        Err(e) => bail!("--set {set}: the value is not TOML: {}", e.message()),
    };
    Ok((key.to_string(), value))
}

/// Puts `value` at the dotted `key` of `table`, creating tables on the way.
fn insert_dotted(table: &mut Table, key: &str, value: Value) -> Result<()> {
    let mut parts: Vec<&str> = key.split('.').map(str::trim).collect();
    let last = parts.pop().context("empty key")?;
    let mut t = table;
    for part in parts {
        let entry = t
            .entry(part.to_string())
            .or_insert_with(|| Value::Table(Table::new()));
        let Value::Table(inner) = entry else {
            bail!("`{key}` goes below `{part}`, which is already set to a value");
        };
        t = inner;
    }
    t.insert(last.to_string(), value);
    Ok(())
}

/// The value at a dotted key.
fn get_dotted<'a>(table: &'a Table, key: &str) -> Option<&'a Value> {
    let mut parts = key.split('.');
    let mut v = table.get(parts.next()?)?;
    for part in parts {
        v = v.as_table()?.get(part)?;
    }
    Some(v)
}

/// Dotted keys of every non-table value of `table`.
fn leaf_keys(table: &Table, prefix: &str) -> Vec<String> {
    table
        .iter()
        .flat_map(|(k, v)| {
            let path = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            match v {
                Value::Table(t) => leaf_keys(t, &path),
                _ => vec![path],
            }
        })
        .collect()
}

/// The repository this crate was built from (two levels above its manifest).
pub fn repository_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A committed file of the repository (default checkpoint, asset): under the repository this
/// `ceer` was built from if it is there, else under the working directory; else an error that
/// names both remedies.
pub fn committed_file(rel: &str, flag: &str) -> Result<PathBuf> {
    let built = repository_root().join(rel);
    if built.exists() {
        return Ok(built);
    }
    let here = PathBuf::from(rel);
    if here.exists() {
        return Ok(here);
    }
    bail!(
        "{rel} is in neither the repository this ceer was built from ({}) nor the working \
         directory: run from the repository root, or pass the file with {flag}",
        built.display()
    )
}

impl Layered for ceer_env::protocol::ProtocolConfig {
    const NAME: &'static str = "protocol";
    fn default_toml() -> Result<String> {
        to_toml(&Self::default())
    }
    fn validate(&self) -> Result<()> {
        ceer_env::protocol::ProtocolConfig::validate(self).map_err(anyhow::Error::from)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn set_values_parse_as_toml_or_bare_strings() {
        let (k, v) = parse_set("env.num_envs=64").unwrap();
        assert_eq!((k.as_str(), v), ("env.num_envs", Value::Integer(64)));
        assert_eq!(parse_set("a=5kp").unwrap().1, Value::String("5kp".into()));
        assert_eq!(
            parse_set("a=[1, 2]").unwrap().1,
            Value::Array(vec![Value::Integer(1), Value::Integer(2)])
        );
        assert!(parse_set("a=[1,").is_err());
        assert!(parse_set("novalue").is_err());
        assert!(parse_set("a..b=1").is_err());
    }

    #[test]
    fn merge_names_unknown_keys_and_type_mismatches() {
        let mut base: Table = toml::from_str("[env]\nnum_envs = 4\ndt = 0.5").unwrap();
        let bad: Table = toml::from_str("[env]\nnum_env = 4").unwrap();
        let err = merge(&mut base.clone(), bad, "").unwrap_err().to_string();
        assert!(err.contains("`env.num_env`"), "{err}");
        let bad: Table = toml::from_str("[env]\nnum_envs = \"x\"").unwrap();
        let err = merge(&mut base.clone(), bad, "").unwrap_err().to_string();
        assert!(err.contains("`env.num_envs` must be an integer"), "{err}");
        let good: Table = toml::from_str("[env]\ndt = 1").unwrap();
        merge(&mut base, good, "").unwrap();
        assert_eq!(get_dotted(&base, "env.dt"), Some(&Value::Float(1.0)));
    }
}
