//! The `[airway]` section: grow a tree from a preset with overrides, or use an airway folder.

use std::collections::BTreeMap;
use std::path::PathBuf;

use bronchosim::anatomy::{AnatomyError, TreeParams};
use serde::de::{Error as _, Unexpected};
use serde::{Deserialize, Deserializer, Serialize};

use crate::error::Problem;

/// The keys of `[airway]` that are not tree parameters.
const OWN_KEYS: [&str; 2] = ["preset", "path"];

/// The presets [`TreeParams::preset`] knows.
const PRESETS: &str = "adult, small, large";

/// The `[airway]` section as written: a `preset` plus any [`TreeParams`] field as an override,
/// or a `path` to an existing airway folder (not both).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct AirwaySpec {
    /// Tree preset name (`adult`, `small`, `large`); absent means `adult` (when no `path`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub preset: Option<String>,
    /// An existing airway folder to fly through instead of growing one; relative paths are
    /// relative to the scenario file's folder. It is only read, never written.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub path: Option<String>,
    /// `TreeParams` fields that replace the preset's values, by field name, as written.
    #[serde(flatten)]
    pub overrides: BTreeMap<String, toml::Value>,
}

/// Where a run's airway comes from, once `[airway]` is resolved.
#[derive(Clone, Debug, PartialEq)]
pub enum AirwaySource {
    /// Grow a tree from these parameters and the scenario seed.
    Grow(TreeParams),
    /// Load the airway folder at this path (as written; relative to the scenario file).
    Folder(PathBuf),
}

impl<'de> Deserialize<'de> for AirwaySpec {
    /// Reads the table as it is and sorts its keys into `preset`, `path` and overrides; which
    /// overrides are allowed is checked by [`AirwaySpec::resolve`] so that errors can name the
    /// key and list the tree parameters.
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let mut table = toml::Table::deserialize(deserializer)?;
        let mut take_string = |key: &str| match table.remove(key) {
            None => Ok(None),
            Some(toml::Value::String(s)) => Ok(Some(s)),
            Some(other) => Err(D::Error::invalid_type(
                Unexpected::Other(other.type_str()),
                &"a string",
            )),
        };
        let preset = take_string("preset")?;
        let path = take_string("path")?;
        Ok(AirwaySpec {
            preset,
            path,
            overrides: table.into_iter().collect(),
        })
    }
}

/// The tree parameters as a TOML table, for merging overrides and listing allowed keys.
fn params_table(params: &TreeParams) -> Result<toml::Table, Problem> {
    toml::Table::try_from(params).map_err(|e| Problem::WrongType {
        field: "airway".to_owned(),
        message: format!("the tree parameters cannot be written as TOML ({e})"),
    })
}

impl AirwaySpec {
    /// Whether nothing is set (the adult preset), so that writing can leave the section out.
    pub fn is_default(&self) -> bool {
        *self == AirwaySpec::default()
    }

    /// Checks the section and says where the airway comes from: the preset with every
    /// override applied and validated, or the folder.
    pub fn resolve(&self) -> Result<AirwaySource, Problem> {
        if let Some(path) = &self.path {
            if let Some(preset) = &self.preset {
                return Err(Problem::Conflict {
                    field: "airway.path".to_owned(),
                    other: "airway.preset".to_owned(),
                    reason: format!(
                        "an airway folder is flown as it is, so it has no preset; remove \
                         `preset = {preset:?}` or `path`"
                    ),
                });
            }
            if let Some(key) = self.overrides.keys().next() {
                return Err(Problem::Conflict {
                    field: format!("airway.{key}"),
                    other: "airway.path".to_owned(),
                    reason: "an airway folder is flown as it is, so tree parameters cannot \
                             override it; remove the overrides or `path`"
                        .to_owned(),
                });
            }
            if path.trim().is_empty() {
                return Err(Problem::OutOfRange {
                    field: "airway.path".to_owned(),
                    value: format!("{path:?}"),
                    allowed: "the path of an airway folder".to_owned(),
                });
            }
            return Ok(AirwaySource::Folder(PathBuf::from(path)));
        }
        let preset = self.preset.as_deref().unwrap_or("adult");
        let base = TreeParams::preset(preset).map_err(|_| Problem::OutOfRange {
            field: "airway.preset".to_owned(),
            value: format!("{preset:?}"),
            allowed: PRESETS.to_owned(),
        })?;
        let base_table = params_table(&base)?;
        for (key, value) in &self.overrides {
            if !base_table.contains_key(key) {
                let allowed: Vec<String> = OWN_KEYS
                    .iter()
                    .copied()
                    .chain(base_table.keys().map(String::as_str))
                    .map(|k| format!("`{k}`"))
                    .collect();
                return Err(Problem::UnknownKey {
                    field: format!("airway.{key}"),
                    allowed: allowed.join(", "),
                });
            }
            // One override at a time, so a type error names its key.
            let mut single = base_table.clone();
            single.insert(key.clone(), value.clone());
            single
                .try_into::<TreeParams>()
                .map_err(|e| Problem::WrongType {
                    field: format!("airway.{key}"),
                    message: e.message().trim().to_owned(),
                })?;
        }
        let mut merged = base_table;
        merged.extend(self.overrides.clone());
        let params = merged
            .try_into::<TreeParams>()
            .map_err(|e| Problem::WrongType {
                field: "airway".to_owned(),
                message: e.message().trim().to_owned(),
            })?;
        params.validate().map_err(|e| match e {
            AnatomyError::InvalidParam {
                field,
                value,
                allowed,
            } => Problem::OutOfRange {
                field: format!("airway.{field}"),
                value,
                allowed,
            },
            AnatomyError::UnknownPreset { name } => Problem::OutOfRange {
                field: "airway.preset".to_owned(),
                value: format!("{name:?}"),
                allowed: PRESETS.to_owned(),
            },
        })?;
        Ok(AirwaySource::Grow(params))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(preset: Option<&str>, overrides: &[(&str, toml::Value)]) -> AirwaySpec {
        AirwaySpec {
            preset: preset.map(str::to_owned),
            path: None,
            overrides: overrides
                .iter()
                .map(|(k, v)| ((*k).to_owned(), v.clone()))
                .collect(),
        }
    }

    #[test]
    fn preset_and_overrides_resolve() {
        let source = spec(Some("small"), &[("curvature", toml::Value::Float(0.05))])
            .resolve()
            .expect("valid");
        let AirwaySource::Grow(params) = source else {
            panic!("expected a grown airway, got {source:?}");
        };
        assert_eq!(params.scale, 0.8);
        assert_eq!(params.curvature, 0.05);
        // An integer is accepted where the parameter is a float.
        let source = spec(None, &[("trachea_length_mm", toml::Value::Integer(100))])
            .resolve()
            .expect("integer for a float");
        assert!(matches!(source, AirwaySource::Grow(p) if p.trachea_length_mm == 100.0));
    }

    #[test]
    fn bad_overrides_name_the_key() {
        let err = spec(None, &[("sclae", toml::Value::Float(1.0))])
            .resolve()
            .expect_err("unknown");
        assert!(matches!(&err, Problem::UnknownKey { field, allowed }
            if field == "airway.sclae" && allowed.contains("`scale`") && allowed.contains("`preset`")));
        let err = spec(None, &[("scale", toml::Value::String("big".into()))])
            .resolve()
            .expect_err("type");
        assert!(matches!(&err, Problem::WrongType { field, .. } if field == "airway.scale"));
        let err = spec(None, &[("scale", toml::Value::Float(3.0))])
            .resolve()
            .expect_err("range");
        assert!(matches!(&err, Problem::OutOfRange { field, .. } if field == "airway.scale"));
        let err = spec(Some("giant"), &[]).resolve().expect_err("preset");
        assert!(matches!(&err, Problem::OutOfRange { field, allowed, .. }
            if field == "airway.preset" && allowed.contains("small")));
    }

    #[test]
    fn path_excludes_preset_and_overrides() {
        let mut s = spec(None, &[("scale", toml::Value::Float(0.9))]);
        s.path = Some("airways/p1".to_owned());
        assert!(
            matches!(s.resolve(), Err(Problem::Conflict { field, .. }) if field == "airway.scale")
        );
        s.overrides.clear();
        assert_eq!(
            s.resolve(),
            Ok(AirwaySource::Folder(PathBuf::from("airways/p1")))
        );
        s.preset = Some("adult".to_owned());
        assert!(
            matches!(s.resolve(), Err(Problem::Conflict { field, .. }) if field == "airway.path")
        );
    }
}
