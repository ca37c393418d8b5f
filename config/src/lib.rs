//! keyest-config: config files for every role and tool. [`read_toml`] reads a TOML file into a
//! config type, following `extends` overlays; [`parse_toml`] parses text; [`ConfigError`] is the
//! one error a config can give, naming its file or field.
//!
//! Owns: the file format and the overlay rule. Does not own any config type or its ranges
//! (the simulator's, the learner's and each role's live with them and validate themselves).

use std::path::Path;

/// Why a configuration was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("config {origin}: {message}")]
    Parse { origin: String, message: String },
    #[error("config field `{field}` = {value}: {why}")]
    OutOfRange {
        field: String,
        value: String,
        why: String,
    },
}

/// Parses TOML text into `T`; `origin` names the source in errors (unknown keys and wrong
/// types are reported by serde with the key's name).
pub fn parse_toml<T: serde::de::DeserializeOwned>(
    text: &str,
    origin: &str,
) -> Result<T, ConfigError> {
    toml::from_str(text).map_err(|e| ConfigError::Parse {
        origin: origin.to_string(),
        message: e.to_string(),
    })
}

/// Reads a TOML file into `T`. A file may start from another one: `extends = "base.toml"`
/// (relative to the file) takes every value of the base and overrides those the file sets,
/// table by table, so a recipe states only how it differs from its preset.
pub fn read_toml<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, ConfigError> {
    let table = read_overlaid(path, 0)?;
    toml::Value::Table(table)
        .try_into()
        .map_err(|e: toml::de::Error| ConfigError::Parse {
            origin: path.display().to_string(),
            message: e.to_string(),
        })
}

/// Longest chain of `extends` (a longer one is taken for a cycle).
const MAX_EXTENDS: usize = 8;

fn read_overlaid(path: &Path, depth: usize) -> Result<toml::Table, ConfigError> {
    let origin = path.display().to_string();
    if depth > MAX_EXTENDS {
        return Err(ConfigError::Parse {
            origin,
            message: format!("`extends` chains more than {MAX_EXTENDS} files (a cycle?)"),
        });
    }
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
        path: origin.clone(),
        source,
    })?;
    let mut table: toml::Table = parse_toml(&text, &origin)?;
    let Some(base) = table.remove("extends") else {
        return Ok(table);
    };
    let Some(base) = base.as_str() else {
        return Err(ConfigError::Parse {
            origin,
            message: "`extends` must be the path of the config this one starts from".into(),
        });
    };
    let base_path = path.parent().unwrap_or(Path::new(".")).join(base);
    let mut merged = read_overlaid(&base_path, depth + 1)?;
    overlay(&mut merged, table);
    Ok(merged)
}

/// Sets `over`'s values on `base`: tables merge key by key, anything else is replaced.
fn overlay(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => overlay(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}
