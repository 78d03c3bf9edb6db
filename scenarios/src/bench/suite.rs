//! Suites: named sets of cases (scenario × methods), each a TOML file of `scenarios/suites/`.
//!
//! ```toml
//! name = "ci"
//! description = "Short cases that guard the tracker on every submission."
//!
//! [[case]]
//! scenario = "bubbles-at-carina"   # a library name
//! methods = ["pansv2", "no-reinit"]
//! frames = 120                     # optional: flight length override
//! seed = 4                         # optional: [scenario].seed override (a new patient)
//! id = "bubbles"                   # optional: the case's folder name (default: scenario)
//!
//! [case.expect.pansv2]             # optional: bounds per method (the `[expect]` fields)
//! sr5_min = 0.9
//!
//! [expect.pansv2]                  # optional: bounds on the suite's pooled figures
//! sr5_min = 0.85
//! ```

use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;

use bronchosim_tracker::TrackerParams;
use serde::{Deserialize, Serialize};

use crate::expect::ExpectSpec;
use crate::{Scenario, ScenarioError, library};

/// How a case is tracked: the paper's baselines and PANSv2's ablations.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Depth registration alone: the depth term, no landmarks, no centerline, no re-init.
    DepthReg,
    /// Every term but no re-initialisation (PANS without recovery).
    NoReinit,
    /// The full method.
    Pansv2,
    /// PANSv2 without the depth term.
    NoDepth,
    /// PANSv2 without the landmark term.
    NoLandmarks,
    /// PANSv2 without the centerline term.
    NoCenterline,
}

impl Method {
    /// Every method, in the order tables list them.
    pub const ALL: [Method; 6] = [
        Method::DepthReg,
        Method::NoReinit,
        Method::Pansv2,
        Method::NoDepth,
        Method::NoLandmarks,
        Method::NoCenterline,
    ];

    /// The method's name in files and tables.
    pub fn name(self) -> &'static str {
        match self {
            Method::DepthReg => "depth-reg",
            Method::NoReinit => "no-reinit",
            Method::Pansv2 => "pansv2",
            Method::NoDepth => "no-depth",
            Method::NoLandmarks => "no-landmarks",
            Method::NoCenterline => "no-centerline",
        }
    }

    /// A one-line description for tables and `--help`.
    pub fn description(self) -> &'static str {
        match self {
            Method::DepthReg => "depth term only, no re-initialisation",
            Method::NoReinit => "all terms, no re-initialisation (PANS-like)",
            Method::Pansv2 => "all terms and automatic re-initialisation",
            Method::NoDepth => "PANSv2 without the depth term",
            Method::NoLandmarks => "PANSv2 without the landmark term",
            Method::NoCenterline => "PANSv2 without the centerline term",
        }
    }

    /// The scenario's tracker settings with this method's switches applied.
    pub fn params(self, base: &TrackerParams) -> TrackerParams {
        let mut p = base.clone();
        match self {
            Method::DepthReg => {
                p.use_landmarks = false;
                p.use_centerline = false;
                p.reinit = false;
            }
            Method::NoReinit => p.reinit = false,
            Method::Pansv2 => {}
            Method::NoDepth => p.use_depth = false,
            Method::NoLandmarks => p.use_landmarks = false,
            Method::NoCenterline => p.use_centerline = false,
        }
        p
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Method {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Method::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| format!("unknown method `{s}`: allowed {}", method_names()))
    }
}

fn method_names() -> String {
    Method::ALL.map(Method::name).join(", ")
}

/// One case of a suite as its file gives it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaseSpec {
    /// Folder name of the case (default: the scenario's name).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<String>,
    /// A library scenario's name.
    pub scenario: String,
    /// Overrides `[scenario].seed`: the same procedure on another synthetic patient.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// Overrides the flight's length, frames.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frames: Option<u32>,
    /// Methods to track the case with.
    pub methods: Vec<Method>,
    /// Bounds per method name.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub expect: BTreeMap<Method, ExpectSpec>,
}

/// A suite file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Suite {
    /// The suite's name.
    pub name: String,
    /// What the suite is for.
    #[serde(default)]
    pub description: String,
    /// The cases, in table order; `--shard i/N` takes every N-th from the i-th.
    #[serde(rename = "case")]
    pub cases: Vec<CaseSpec>,
    /// Bounds on the suite's pooled figures, per method.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub expect: BTreeMap<Method, ExpectSpec>,
}

/// A case ready to run: its id, the resolved scenario and its methods.
#[derive(Clone, Debug)]
pub struct Case {
    /// Folder name, unique in the suite.
    pub id: String,
    /// The scenario with the case's overrides applied.
    pub scenario: Scenario,
    /// Methods, in the order the suite gives them.
    pub methods: Vec<Method>,
    /// Bounds per method.
    pub expect: BTreeMap<Method, ExpectSpec>,
}

/// Why a suite could not be read.
#[derive(Debug, thiserror::Error)]
pub enum SuiteError {
    /// No built-in suite has this name.
    #[error("unknown suite `{0}`: built in are {names}", names = BUILTIN.map(|(n, _)| n).join(", "))]
    Unknown(String),
    /// The suite file does not parse or breaks a rule.
    #[error("suite {file}: {message}")]
    Invalid {
        /// The suite file.
        file: String,
        /// What is wrong, naming the field.
        message: String,
    },
    /// A case's scenario is not in the library or not valid.
    #[error("suite {file}, case `{case}`: {source}")]
    Scenario {
        /// The suite file.
        file: String,
        /// The case id.
        case: String,
        /// The scenario's problem.
        source: Box<ScenarioError>,
    },
    /// A case's overrides make its scenario invalid.
    #[error("suite {file}, case `{case}`: {problem}")]
    CaseInvalid {
        /// The suite file.
        file: String,
        /// The case id.
        case: String,
        /// What is wrong, naming the field.
        problem: Box<crate::Problem>,
    },
}

/// The built-in suites: name and file text.
pub const BUILTIN: [(&str, &str); 2] = [
    ("ci", include_str!("../../suites/ci.toml")),
    ("paper10", include_str!("../../suites/paper10.toml")),
];

/// The built-in suite `name`.
pub fn builtin(name: &str) -> Result<Suite, SuiteError> {
    let (_, text) = BUILTIN
        .iter()
        .find(|(n, _)| *n == name)
        .ok_or_else(|| SuiteError::Unknown(name.to_owned()))?;
    Suite::from_str(text, &format!("scenarios/suites/{name}.toml"))
}

impl Suite {
    /// Parses and checks a suite file's text (`file` names it in errors).
    pub fn from_str(text: &str, file: &str) -> Result<Suite, SuiteError> {
        let invalid = |message: String| SuiteError::Invalid {
            file: file.to_owned(),
            message,
        };
        let suite: Suite = toml::from_str(text).map_err(|e| invalid(e.to_string()))?;
        if suite.cases.is_empty() {
            return Err(invalid(
                "`case` is empty: a suite needs at least one case".into(),
            ));
        }
        let mut ids = std::collections::BTreeSet::new();
        for (i, c) in suite.cases.iter().enumerate() {
            let id = c.id();
            if !valid_id(id) {
                return Err(invalid(format!(
                    "case[{i}].id `{id}`: allowed letters, digits, `-`, `_`, `.` (a folder name)"
                )));
            }
            if !ids.insert(id.to_owned()) {
                return Err(invalid(format!("case[{i}].id `{id}` is used twice")));
            }
            if c.methods.is_empty() {
                return Err(invalid(format!(
                    "case[{i}].methods is empty: allowed {}",
                    method_names()
                )));
            }
            if let Some(m) = c.expect.keys().find(|m| !c.methods.contains(m)) {
                return Err(invalid(format!(
                    "case[{i}].expect.{m}: the case does not run method {m}"
                )));
            }
            for (m, e) in &c.expect {
                e.validate()
                    .map_err(|p| invalid(format!("case[{i}].expect.{m}: {p}")))?;
            }
        }
        for (m, e) in &suite.expect {
            e.validate()
                .map_err(|p| invalid(format!("expect.{m}: {p}")))?;
        }
        Ok(suite)
    }

    /// Every case resolved against the library, in suite order.
    pub fn resolve(&self, file: &str) -> Result<Vec<Case>, SuiteError> {
        self.cases
            .iter()
            .map(|c| {
                let err = |source| SuiteError::Scenario {
                    file: file.to_owned(),
                    case: c.id().to_owned(),
                    source: Box::new(source),
                };
                let mut scenario = library::get(&c.scenario).map_err(err)?;
                scenario.scenario.name = c.id().to_owned();
                if let Some(seed) = c.seed {
                    scenario.scenario.seed = seed;
                }
                if let Some(frames) = c.frames {
                    scenario.flight.frames = Some(frames);
                    scenario.flight.duration_s = None;
                }
                scenario
                    .validate()
                    .map_err(|problem| SuiteError::CaseInvalid {
                        file: file.to_owned(),
                        case: c.id().to_owned(),
                        problem: Box::new(problem),
                    })?;
                Ok(Case {
                    id: c.id().to_owned(),
                    scenario,
                    methods: c.methods.clone(),
                    expect: c.expect.clone(),
                })
            })
            .collect()
    }

    /// Methods any case runs, in table order.
    pub fn methods(&self) -> Vec<Method> {
        Method::ALL
            .into_iter()
            .filter(|m| self.cases.iter().any(|c| c.methods.contains(m)))
            .collect()
    }
}

impl CaseSpec {
    /// The case's folder name.
    pub fn id(&self) -> &str {
        self.id.as_deref().unwrap_or(&self.scenario)
    }
}

fn valid_id(id: &str) -> bool {
    !id.is_empty()
        && id != "."
        && id != ".."
        && id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_suites_resolve_against_the_library() {
        for (name, _) in BUILTIN {
            let suite = builtin(name).expect(name);
            assert_eq!(suite.name, name);
            let cases = suite.resolve(name).expect("cases resolve");
            assert!(!cases.is_empty());
        }
        assert!(matches!(builtin("nope"), Err(SuiteError::Unknown(_))));
    }

    #[test]
    fn paper10_is_ten_patients_with_every_method_and_paper_lengths() {
        let suite = builtin("paper10").expect("paper10");
        let cases = suite.resolve("paper10").expect("cases");
        assert_eq!(cases.len(), 10);
        let seeds: std::collections::BTreeSet<u64> =
            cases.iter().map(|c| c.scenario.scenario.seed).collect();
        assert_eq!(seeds.len(), 10, "ten different patients");
        let frames: Vec<u32> = cases
            .iter()
            .map(|c| c.scenario.flight.frames.expect("frames set"))
            .collect();
        assert!(
            frames.iter().all(|f| (1200..=2000).contains(f)),
            "{frames:?}"
        );
        let mean = f64::from(frames.iter().sum::<u32>()) / frames.len() as f64;
        assert!((mean - 1544.0).abs() < 20.0, "mean {mean}");
        for c in &cases {
            assert_eq!(c.methods, Method::ALL.to_vec());
        }
    }

    #[test]
    fn methods_switch_the_terms_the_paper_names() {
        let base = TrackerParams::default();
        let d = Method::DepthReg.params(&base);
        assert!(d.use_depth && !d.use_landmarks && !d.use_centerline && !d.reinit);
        assert!(!Method::NoReinit.params(&base).reinit);
        assert_eq!(Method::Pansv2.params(&base), base);
        assert!(!Method::NoDepth.params(&base).use_depth);
        assert!(!Method::NoLandmarks.params(&base).use_landmarks);
        assert!(!Method::NoCenterline.params(&base).use_centerline);
        for m in Method::ALL {
            assert_eq!(m.name().parse::<Method>(), Ok(m));
        }
        assert!(
            "fast"
                .parse::<Method>()
                .expect_err("unknown method")
                .contains("pansv2")
        );
    }

    #[test]
    fn bad_suites_name_the_field() {
        let ok = "name = \"s\"\n[[case]]\nscenario = \"quickstart\"\nmethods = [\"pansv2\"]\n";
        assert!(Suite::from_str(ok, "s.toml").is_ok());
        for (text, needle) in [
            (ok.replace("pansv2", "fast"), "unknown variant"),
            (ok.replace("[\"pansv2\"]", "[]"), "case[0].methods"),
            (format!("{ok}id = \"../x\"\n"), "case[0].id"),
            (
                format!("{ok}[case.expect.no-depth]\nsr5_min = 0.5\n"),
                "case[0].expect.no-depth",
            ),
            (
                format!("{ok}[case.expect.pansv2]\nsr5_min = 1.5\n"),
                "sr5_min",
            ),
            (
                format!("{ok}[[case]]\nscenario = \"quickstart\"\nmethods = [\"pansv2\"]\n"),
                "used twice",
            ),
            ("name = \"s\"\ncase = []\n".to_owned(), "at least one case"),
        ] {
            let err = Suite::from_str(&text, "s.toml")
                .expect_err(&text)
                .to_string();
            assert!(err.contains(needle) && err.contains("s.toml"), "{err}");
        }
        let unknown = ok.replace("quickstart", "no-such-scenario");
        let suite = Suite::from_str(&unknown, "s.toml").expect("parses");
        assert!(suite.resolve("s.toml").is_err());
    }
}
