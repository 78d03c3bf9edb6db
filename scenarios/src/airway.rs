//! The `[airway]` section: grow a tree from a preset with overrides, or use an airway folder.

use std::collections::BTreeMap;
use std::path::PathBuf;

use bronchosim::anatomy::{AnatomyError, TreeParams};
use serde::de::{Error as _, Unexpected};
use serde::{Deserialize, Deserializer, Serialize};

use crate::error::{Location, Problem, ScenarioError};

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
            // One override at a time, so a type error names its key (and its range).
            let mut single = base_table.clone();
            single.insert(key.clone(), value.clone());
            single
                .try_into::<TreeParams>()
                .map_err(|e| Problem::WrongType {
                    field: format!("airway.{key}"),
                    message: match allowed_range(&base_table, key) {
                        Some(allowed) => format!("{}; allowed {allowed}", e.message().trim()),
                        None => e.message().trim().to_owned(),
                    },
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

/// Checks that the airway folder `[airway] path` names (relative to `scenario_dir`) loads, for
/// `bronchosim scenarios check`: a run would fail on it only after its setup. Nothing to check
/// for a grown airway.
pub fn check_folder(spec: &AirwaySpec, scenario_dir: &std::path::Path) -> Result<(), Problem> {
    let AirwaySource::Folder(path) = spec.resolve()? else {
        return Ok(());
    };
    let dir = if path.is_absolute() {
        path.clone()
    } else {
        scenario_dir.join(&path)
    };
    bronchosim::airway::Airway::load(&dir)
        .map(|_| ())
        .map_err(|e| Problem::OutOfRange {
            field: "airway.path".to_owned(),
            value: format!("{:?}", path.display().to_string()),
            allowed: format!("an airway folder that loads, and this one does not: {e}"),
        })
}

/// The range [`TreeParams::validate`] allows for `key`, found by asking it about a value no
/// range holds (NaN for a float, 0 or `u32::MAX` for a count), so that a type error can say
/// what is allowed without a second copy of the ranges.
fn allowed_range(base: &toml::Table, key: &str) -> Option<String> {
    let probes = [
        toml::Value::Float(f64::NAN),
        toml::Value::Integer(0),
        toml::Value::Integer(i64::from(u32::MAX)),
    ];
    probes.into_iter().find_map(|probe| {
        let mut table = base.clone();
        table.insert(key.to_owned(), probe);
        let params = table.try_into::<TreeParams>().ok()?;
        match params.validate() {
            Err(AnatomyError::InvalidParam { field, allowed, .. }) if field == key => Some(allowed),
            _ => None,
        }
    })
}

/// `problem` about a field of `[airway]`, renamed to the bare key it has in a file of tree
/// parameters alone (`airway.scale` → `scale`).
fn without_section(problem: Problem) -> Problem {
    let strip = |field: String| {
        field
            .strip_prefix("airway.")
            .map_or_else(|| field.clone(), str::to_owned)
    };
    match problem {
        Problem::UnknownKey { field, allowed } => Problem::UnknownKey {
            field: strip(field),
            allowed,
        },
        Problem::MissingKey { field, hint } => Problem::MissingKey {
            field: strip(field),
            hint,
        },
        Problem::WrongType { field, message } => Problem::WrongType {
            field: strip(field),
            message,
        },
        Problem::OutOfRange {
            field,
            value,
            allowed,
        } => Problem::OutOfRange {
            field: strip(field),
            value,
            allowed,
        },
        Problem::Conflict {
            field,
            other,
            reason,
        } => Problem::Conflict {
            field: strip(field),
            other: strip(other),
            reason,
        },
        Problem::UnsafePath {
            field,
            value,
            reason,
        } => Problem::UnsafePath {
            field: strip(field),
            value,
            reason,
        },
    }
}

/// Reads a file of tree parameters (`bronchosim grow --params`): [`TreeParams`] fields at the
/// top level, each replacing the value of `preset`, checked as `[airway]` overrides are. `path`
/// names the file in errors, which give the key, its line and column, and what is allowed.
pub fn params_file(preset: &str, text: &str, path: &str) -> Result<TreeParams, ScenarioError> {
    let at = |pos: usize| {
        let (line, column) = crate::spans::line_column(text, pos);
        Location {
            file: path.to_owned(),
            line,
            column,
        }
    };
    let table: BTreeMap<String, toml::Spanned<toml::Value>> =
        toml::from_str(text).map_err(|e| ScenarioError::Syntax {
            message: e.message().trim().to_owned(),
            field: String::new(),
            at: at(e.span().map_or(0, |s| s.start)),
        })?;
    let spec = AirwaySpec {
        preset: Some(preset.to_owned()),
        path: None,
        overrides: table
            .iter()
            .map(|(k, v)| (k.clone(), v.get_ref().clone()))
            .collect(),
    };
    match spec.resolve() {
        Ok(AirwaySource::Grow(params)) => Ok(params),
        Ok(AirwaySource::Folder(_)) => unreachable!("no `path` was given"),
        Err(problem) => {
            let problem = without_section(problem);
            let pos = table.get(problem.field()).map_or(0, |v| v.span().start);
            Err(ScenarioError::Field {
                problem,
                at: at(pos),
            })
        }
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
    fn a_params_file_names_key_line_column_and_range() {
        let text = "min_diameter_mm = 3.0\nscale = \"big\"\n";
        let err = params_file("adult", text, "p.toml").expect_err("type");
        let msg = err.to_string();
        assert_eq!(err.field(), Some("scale"), "{msg}");
        assert!(
            msg.contains("expected f32; allowed 0.6 to 1.3, at line 2, column 9: p.toml"),
            "{msg}"
        );
        let err = params_file("adult", "host_points = 1.5\n", "p.toml").expect_err("type");
        assert!(err.to_string().contains("allowed 2000 to 200000"), "{err}");
        let err = params_file("adult", "\n\nscale = 9.0\n", "p.toml").expect_err("range");
        assert!(
            err.to_string().contains("line 3, column 9: p.toml"),
            "{err}"
        );
        let err = params_file("adult", "scale = \n", "p.toml").expect_err("syntax");
        assert!(err.to_string().contains("line 1"), "{err}");
        let params = params_file("small", "curvature = 0.05\n", "p.toml").expect("valid");
        assert_eq!((params.scale, params.curvature), (0.8, 0.05));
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
