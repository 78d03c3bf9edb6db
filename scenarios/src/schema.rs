//! The scenario file, schema version 1: its sections, reading with located errors, validation,
//! and writing it back.
//!
//! Reading goes in four steps, each with its own errors:
//! 1. TOML syntax (`toml`'s spanned parser);
//! 2. the `schema` key and the sections a later schema adds, before anything else, so that a
//!    file for a newer bronchosim says so instead of failing on its new keys;
//! 3. serde into the typed sections, every one `deny_unknown_fields`;
//! 4. ranges and combinations ([`Scenario::validate`]).
//!
//! Errors from steps 3 and 4 name a field path; [`SpanIndex`] turns it into a line and column.

use std::path::Path;

use bronchosim::artifacts::{ArtifactEvent, ArtifactKind, ArtifactSpecError};
use bronchosim::camera::Camera;
use bronchosim::flight::{FlightSpec, FlightSpecError};
use serde::{Deserialize, Serialize};
use toml::Spanned;
use toml::de::{DeTable, DeValue};

use crate::airway::{AirwaySource, AirwaySpec};
use crate::camera::{CameraSpec, scale};
use crate::cues::CueSpec;
use bronchosim_tracker::TrackerParams;

use crate::error::{Location, Problem, ScenarioError};
use crate::expect::ExpectSpec;
use crate::output::OutputSpec;
use crate::render::RenderSpec;
use crate::spans::{Part, SpanIndex, line_column};

/// The schema version this build reads and writes.
pub const SCHEMA_VERSION: u32 = 1;

/// Largest scenario file, bytes: far above any real one, small enough that a wrong file (a
/// dataset, a video) is refused at once.
pub const MAX_FILE_BYTES: usize = 1 << 20;

/// Largest seed: TOML integers are signed 64-bit, so larger seeds cannot be written in a file.
pub const MAX_SEED: u64 = i64::MAX as u64;

/// Most patients one scenario may ask for.
pub const MAX_PATIENTS: u32 = 10_000;

/// The `[scenario]` section: what the scenario is and the seed everything is drawn from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioInfo {
    /// Short name: letters, digits, `-`, `_` and `.`, starting with a letter or digit; used in
    /// manifests and reports.
    pub name: String,
    /// What the scenario is for, in a sentence or two.
    #[serde(default)]
    pub description: String,
    /// The one seed of the run; every random draw derives from it (0 is a seed like any other).
    pub seed: u64,
    /// Number of synthetic patients, each with its own derived seed, airway and flight.
    #[serde(default = "one_patient")]
    pub patients: u32,
}

fn one_patient() -> u32 {
    1
}

/// A scenario: everything that fixes a run, read from a schema-1 TOML file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// The schema version; always [`SCHEMA_VERSION`] once read.
    pub schema: u32,
    /// Name, description, seed, number of patients.
    pub scenario: ScenarioInfo,
    /// Where the airway comes from.
    #[serde(default, skip_serializing_if = "AirwaySpec::is_default")]
    pub airway: AirwaySpec,
    /// The camera.
    #[serde(default, skip_serializing_if = "CameraSpec::is_default")]
    pub camera: CameraSpec,
    /// How the scope moves.
    pub flight: FlightSpec,
    /// Artifact events, in any order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub artifacts: Vec<ArtifactEvent>,
    /// Renderer, image size, channels, exposure.
    #[serde(default)]
    pub render: RenderSpec,
    /// What is written where inside the output folder.
    #[serde(default)]
    pub output: OutputSpec,
    /// The cue models of a closed-loop run (`bronchosim run`): ground truth perturbed, or
    /// ONNX networks on the rendered frames.
    #[serde(default)]
    pub cues: CueSpec,
    /// The tracker's weights, threshold and switches (`bronchosim run`).
    #[serde(default)]
    pub tracker: TrackerParams,
    /// Pass/fail bounds on a closed-loop run's metrics; a miss makes `bronchosim run` exit 1.
    #[serde(default, skip_serializing_if = "is_default_expect")]
    pub expect: ExpectSpec,
}

fn is_default_expect(e: &ExpectSpec) -> bool {
    *e == ExpectSpec::default()
}

/// Reads and checks the scenario file at `path`.
pub fn load(path: impl AsRef<Path>) -> Result<Scenario, ScenarioError> {
    let path = path.as_ref();
    let shown = path.display().to_string();
    let text = std::fs::read(path).map_err(|source| ScenarioError::Io {
        source,
        path: shown.clone(),
    })?;
    if text.len() > MAX_FILE_BYTES {
        return Err(ScenarioError::Io {
            source: std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!(
                    "the file has {} bytes; scenario files have at most {MAX_FILE_BYTES}",
                    text.len()
                ),
            ),
            path: shown,
        });
    }
    let text = String::from_utf8(text).map_err(|e| ScenarioError::Io {
        source: std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!(
                "not UTF-8 text (invalid byte at offset {})",
                e.utf8_error().valid_up_to()
            ),
        ),
        path: shown.clone(),
    })?;
    from_str(&text, &shown)
}

/// Reads and checks a scenario from `text`; `path_for_messages` names it in errors.
pub fn from_str(text: &str, path_for_messages: &str) -> Result<Scenario, ScenarioError> {
    let cx = Context {
        text,
        file: path_for_messages,
        index: SpanIndex::default(),
    };
    if text.len() > MAX_FILE_BYTES {
        return Err(ScenarioError::Syntax {
            message: format!(
                "the text has {} bytes; scenario files have at most {MAX_FILE_BYTES}",
                text.len()
            ),
            field: String::new(),
            at: cx.location(0),
        });
    }
    let (doc, errors) = DeTable::parse_recoverable(text);
    let cx = Context {
        index: SpanIndex::new(&doc),
        ..cx
    };
    if let Some(err) = errors.first() {
        let pos = err.span().map_or(0, |s| s.start);
        return Err(ScenarioError::Syntax {
            message: err.message().trim().to_owned(),
            field: cx.index.path_containing(pos),
            at: cx.location(pos),
        });
    }
    cx.precheck(&doc)?;
    let scenario =
        Scenario::deserialize(toml::de::Deserializer::from(doc)).map_err(|e| cx.serde_error(&e))?;
    scenario.validate().map_err(|p| cx.field_error(p))?;
    Ok(scenario)
}

/// Where field `field` (a dotted path such as `flight.start_mm` or `flight.route[2]`) is
/// written in the scenario text `text`, for errors found after reading, when the scenario meets
/// its airway (a route name this airway lacks, a start past its trachea). A field left at its
/// default points at the nearest table that is written (`[flight]`); `None` when the text does
/// not parse.
pub fn locate_field(text: &str, path_for_messages: &str, field: &str) -> Option<Location> {
    let (doc, errors) = DeTable::parse_recoverable(text);
    if !errors.is_empty() {
        return None;
    }
    let index = SpanIndex::new(&doc);
    let (line, column) = line_column(text, index.span_of(field, Part::Value).start);
    Some(Location {
        file: path_for_messages.to_owned(),
        line,
        column,
    })
}

/// A file being read: its text, its name for messages and its span index.
struct Context<'a> {
    text: &'a str,
    file: &'a str,
    index: SpanIndex,
}

impl Context<'_> {
    fn location(&self, pos: usize) -> Location {
        let (line, column) = line_column(self.text, pos);
        Location {
            file: self.file.to_owned(),
            line,
            column,
        }
    }

    /// Step 2: `schema` first, then the sections of later schemas, then the types of the two
    /// `[airway]` keys that are not tree parameters (serde sees that table as a map).
    fn precheck(&self, doc: &Spanned<DeTable<'_>>) -> Result<(), ScenarioError> {
        let root = doc.get_ref();
        let Some(schema) = root.get("schema") else {
            return Err(ScenarioError::MissingSchema {
                supported: SCHEMA_VERSION,
                at: self.location(0),
            });
        };
        let at = self.location(schema.span().start);
        let version = match schema.get_ref() {
            DeValue::Integer(i) => i64::from_str_radix(i.as_str(), i.radix()).ok(),
            other => {
                return Err(self.field_error(Problem::WrongType {
                    field: "schema".to_owned(),
                    message: format!(
                        "found a {}, expected the whole number {SCHEMA_VERSION}",
                        other.type_str()
                    ),
                }));
            }
        };
        match version {
            Some(v) if v == i64::from(SCHEMA_VERSION) => {}
            Some(v) if v > i64::from(SCHEMA_VERSION) => {
                return Err(ScenarioError::FutureSchema {
                    found: v,
                    supported: SCHEMA_VERSION,
                    at,
                });
            }
            _ => {
                return Err(self.field_error(Problem::OutOfRange {
                    field: "schema".to_owned(),
                    value: self.text.get(schema.span()).unwrap_or("?").to_owned(),
                    allowed: SCHEMA_VERSION.to_string(),
                }));
            }
        }
        if let Some(DeValue::Table(airway)) = root.get("airway").map(Spanned::get_ref) {
            for key in ["preset", "path"] {
                if let Some(value) = airway.get(key)
                    && !matches!(value.get_ref(), DeValue::String(_))
                {
                    return Err(self.field_error(Problem::WrongType {
                        field: format!("airway.{key}"),
                        message: format!(
                            "invalid type: {}, expected a string",
                            value.get_ref().type_str()
                        ),
                    }));
                }
            }
        }
        Ok(())
    }

    /// Step 3's errors: serde's message and toml's span, turned into a field path.
    fn serde_error(&self, err: &toml::de::Error) -> ScenarioError {
        let message = err.message().trim();
        let span = err.span().unwrap_or(0..0);
        let problem = if let Some(rest) = message.strip_prefix("missing field `") {
            let name = rest.split('`').next().unwrap_or_default();
            let table = self.index.table_at(&span);
            let field = if table.is_empty() {
                name.to_owned()
            } else {
                format!("{table}.{name}")
            };
            Problem::MissingKey {
                hint: missing_hint(&field),
                field,
            }
        } else if message.starts_with("unknown field `") {
            Problem::UnknownKey {
                field: self.index.path_at(&span),
                allowed: allowed_keys(message),
            }
        } else {
            Problem::WrongType {
                field: self.index.path_at(&span),
                message: message.to_owned(),
            }
        };
        // A missing key has no span of its own: point at its table's header.
        let pos = match &problem {
            Problem::MissingKey { .. } if !span.is_empty() => span.start,
            _ => self.span_for(&problem).start,
        };
        ScenarioError::Field {
            problem,
            at: self.location(pos),
        }
    }

    fn span_for(&self, problem: &Problem) -> std::ops::Range<usize> {
        let part = match problem {
            Problem::UnknownKey { .. } | Problem::MissingKey { .. } | Problem::Conflict { .. } => {
                Part::Key
            }
            Problem::WrongType { .. } | Problem::OutOfRange { .. } | Problem::UnsafePath { .. } => {
                Part::Value
            }
        };
        self.index.span_of(problem.field(), part)
    }

    /// Step 4's errors: a field path, placed in the file.
    fn field_error(&self, problem: Problem) -> ScenarioError {
        let pos = self.span_for(&problem).start;
        ScenarioError::Field {
            problem,
            at: self.location(pos),
        }
    }
}

/// The allowed keys from serde's "unknown field `x`, expected one of `a`, `b`" message.
fn allowed_keys(message: &str) -> String {
    if let Some((_, list)) = message.split_once("expected one of ") {
        list.to_owned()
    } else if let Some((_, list)) = message.split_once(", expected ") {
        list.to_owned()
    } else {
        "no keys in this table".to_owned()
    }
}

/// What to write for a required key that is missing.
fn missing_hint(field: &str) -> String {
    let name = field.rsplit('.').next().unwrap_or(field);
    let hint = match (field, name) {
        ("scenario", _) => {
            "every scenario has a [scenario] section with at least `name` and `seed`"
        }
        ("flight", _) => "every scenario has a [flight] section with at least `kind`",
        (_, "seed") => {
            "a whole number from 0 to 9223372036854775807; the same seed gives the same run"
        }
        (_, "name") => "a short name of letters, digits, `-`, `_` and `.`",
        ("flight.kind", _) => "`route` or `survey`",
        (f, "kind") if f.starts_with("flight.wall_events") => "`approach` or `contact`",
        (f, "kind") if f.starts_with("artifacts") => {
            "one of bubbles, mucus, motion_blur, specular, overexposure, underexposure, \
             defocus, red_out, noise, compression"
        }
        (_, "start_s") => "the time it begins, seconds from the start of the flight",
        (_, "duration_s") => "how long it lasts, seconds",
        (_, "to") => "the branch whose distal carina the scope pulls back to",
        _ => "this key is required (see scenarios/README.md)",
    };
    hint.to_owned()
}

fn flight_problem(err: FlightSpecError) -> Problem {
    match err {
        FlightSpecError::Invalid {
            field,
            value,
            allowed,
        } => Problem::OutOfRange {
            field: format!("flight.{field}"),
            value,
            allowed,
        },
        FlightSpecError::Conflict {
            field,
            other,
            reason,
        } => Problem::Conflict {
            field: format!("flight.{field}"),
            other: format!("flight.{other}"),
            reason,
        },
    }
}

fn artifact_problem(i: usize, err: ArtifactSpecError) -> Problem {
    match err {
        ArtifactSpecError::Invalid {
            field,
            value,
            allowed,
        } => Problem::OutOfRange {
            field: format!("artifacts[{i}].{field}"),
            value,
            allowed,
        },
        ArtifactSpecError::Conflict {
            field,
            other,
            reason,
        } => Problem::Conflict {
            field: format!("artifacts[{i}].{field}"),
            other: format!("artifacts[{i}].{other}"),
            reason,
        },
    }
}

/// Whether a scenario name is short and safe in file names and reports, on every system (no
/// trailing `.`, which Windows drops, and no Windows device name such as `NUL`).
fn is_valid_name(name: &str) -> bool {
    let mut chars = name.chars();
    let first_ok = chars.next().is_some_and(|c| c.is_ascii_alphanumeric());
    first_ok
        && name.len() <= 64
        && chars.all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
        && crate::output::check_folder_name(name).is_ok()
}

impl Scenario {
    /// Checks every section's ranges and the combinations across sections (exposure against
    /// frame rate, events against the flight's length). [`from_str`] and [`load`] call it;
    /// call it yourself on a scenario built or changed in code.
    pub fn validate(&self) -> Result<(), Problem> {
        if self.schema != SCHEMA_VERSION {
            return Err(Problem::OutOfRange {
                field: "schema".to_owned(),
                value: self.schema.to_string(),
                allowed: SCHEMA_VERSION.to_string(),
            });
        }
        let info = &self.scenario;
        if !is_valid_name(&info.name) {
            return Err(Problem::OutOfRange {
                field: "scenario.name".to_owned(),
                value: format!("{:?}", info.name),
                allowed: "1 to 64 letters, digits, `-`, `_` or `.`, starting with a letter or \
                          digit, not ending with `.`, not a Windows device name (CON, NUL, \
                          COM1, ...)"
                    .to_owned(),
            });
        }
        if info.description.chars().count() > 4000 {
            return Err(Problem::OutOfRange {
                field: "scenario.description".to_owned(),
                value: format!("a text of {} characters", info.description.chars().count()),
                allowed: "at most 4000 characters".to_owned(),
            });
        }
        if info.seed > MAX_SEED {
            return Err(Problem::OutOfRange {
                field: "scenario.seed".to_owned(),
                value: info.seed.to_string(),
                allowed: format!("0 to {MAX_SEED} (TOML integers are signed 64-bit)"),
            });
        }
        if !(1..=MAX_PATIENTS).contains(&info.patients) {
            return Err(Problem::OutOfRange {
                field: "scenario.patients".to_owned(),
                value: info.patients.to_string(),
                allowed: format!("1 to {MAX_PATIENTS}"),
            });
        }
        self.airway.resolve()?;
        self.render.validate()?;
        let camera = self.camera()?;
        self.flight.validate().map_err(flight_problem)?;
        for (i, event) in self.artifacts.iter().enumerate() {
            event.validate().map_err(|e| artifact_problem(i, e))?;
        }
        self.output.validate()?;
        self.cues.validate()?;
        self.tracker.validate().map_err(|e| Problem::OutOfRange {
            field: format!("tracker.{}", e.field),
            value: e.value,
            allowed: e.allowed.to_owned(),
        })?;
        self.expect.validate()?;

        let frame_s = 1.0 / camera.fps;
        if self.render.shutter_s > frame_s {
            return Err(Problem::OutOfRange {
                field: "render.shutter_s".to_owned(),
                value: self.render.shutter_s.to_string(),
                allowed: format!(
                    "0 to {frame_s} s, one frame interval at camera.fps = {}",
                    camera.fps
                ),
            });
        }
        let blur = self
            .artifacts
            .iter()
            .any(|e| e.kind == ArtifactKind::MotionBlur);
        if blur && self.render.subframes < 2 {
            return Err(Problem::OutOfRange {
                field: "render.subframes".to_owned(),
                value: self.render.subframes.to_string(),
                allowed: format!(
                    "2 to {} when [[artifacts]] has a motion_blur event (1 renders no blur)",
                    crate::render::MAX_SUBFRAMES
                ),
            });
        }
        if let Some(duration_s) = self.flight.fixed_duration_s(camera.fps) {
            self.flight
                .check_events_within(duration_s)
                .map_err(flight_problem)?;
            for (i, event) in self.artifacts.iter().enumerate() {
                event
                    .check_within(duration_s)
                    .map_err(|e| artifact_problem(i, e))?;
            }
        }
        Ok(())
    }

    /// The camera every image is rendered with: `[camera]` resolved, then scaled to
    /// `[render]`'s size when that section sets one.
    pub fn camera(&self) -> Result<Camera, Problem> {
        let camera = self.camera.resolve()?;
        match self.render.size() {
            Some((w, h)) => scale(&camera, w, h, "render"),
            None => Ok(camera),
        }
    }

    /// Where the airway comes from (see [`AirwaySpec::resolve`]).
    pub fn airway_source(&self) -> Result<AirwaySource, Problem> {
        self.airway.resolve()
    }

    /// The scenario as a schema-1 TOML file that reads back into an equal scenario.
    pub fn to_toml(&self) -> Result<String, ScenarioError> {
        toml::to_string(self).map_err(|e| ScenarioError::Serialize {
            message: e.to_string(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::SubframeSource;

    const FILE: &str = "tests/t.toml";

    /// A minimal valid file; line numbers in the tests below count from it.
    const BASE: &str = "schema = 1

[scenario]
name = \"t\"
seed = 7

[flight]
kind = \"route\"
route = [\"Trachea\", \"RMB\"]
duration_s = 4.0
";

    fn parse(text: &str) -> Result<Scenario, ScenarioError> {
        from_str(text, FILE)
    }

    #[test]
    fn planning_errors_are_located_in_the_file() {
        let at = |field: &str| locate_field(BASE, FILE, field).map(|l| (l.line, l.column, l.file));
        // `route[1]` is `"RMB"` on line 9; `duration_s` starts at column 14 of line 10.
        assert_eq!(at("flight.route[1]"), Some((9, 21, FILE.to_owned())));
        assert_eq!(at("flight.duration_s"), Some((10, 14, FILE.to_owned())));
        // A field left at its default: the `[flight]` header that would hold it (its key).
        assert_eq!(at("flight.start_mm"), Some((7, 2, FILE.to_owned())));
        assert_eq!(locate_field("schema = [", FILE, "flight.start_mm"), None);
    }

    fn fails(text: &str) -> ScenarioError {
        match parse(text) {
            Ok(s) => panic!("accepted:\n{text}\n{s:?}"),
            Err(e) => e,
        }
    }

    /// The error names `field` at `line`:`column` of [`FILE`], in its fields and its message,
    /// with the file path last.
    fn assert_at(err: &ScenarioError, field: &str, line: usize, column: usize) {
        let msg = err.to_string();
        assert_eq!(err.field(), Some(field), "{msg}");
        let at = err.location().expect("located");
        assert_eq!((at.line, at.column), (line, column), "{msg}");
        assert_eq!(at.file, FILE);
        assert!(msg.contains(field), "{msg}");
        assert!(
            msg.ends_with(&format!("line {line}, column {column}: {FILE}")),
            "{msg}"
        );
    }

    fn problem(err: &ScenarioError) -> &Problem {
        match err {
            ScenarioError::Field { problem, .. } => problem,
            other => panic!("not a field error: {other}"),
        }
    }

    #[test]
    fn base_parses_with_defaults() {
        let s = parse(BASE).expect("valid");
        assert_eq!(s.scenario.patients, 1);
        assert_eq!(s.scenario.seed, 7);
        assert_eq!(s.flight.tremor_amplitude_mm, 0.2);
        assert_eq!(s.camera().expect("camera").width, 256);
        assert_eq!(
            s.airway_source()
                .map(|a| matches!(a, AirwaySource::Grow(_))),
            Ok(true)
        );
    }

    #[test]
    fn unknown_key_lists_the_allowed_keys() {
        let err = fails(&format!("{BASE}tremor_amp = 1.0\n"));
        assert_at(&err, "flight.tremor_amp", 11, 1);
        let Problem::UnknownKey { allowed, .. } = problem(&err) else {
            panic!("{err}");
        };
        assert!(allowed.contains("`tremor_amplitude_mm`"), "{allowed}");
        // A misspelt section is an unknown key of the top level.
        let err = fails(&format!("{BASE}\n[rendr]\nwidth = 64\n"));
        assert_at(&err, "rendr", 12, 2);
        assert!(err.to_string().contains("`render`"), "{err}");
    }

    #[test]
    fn wrong_type_names_the_value() {
        let err = fails(&BASE.replace("seed = 7", "seed = \"seven\""));
        assert_at(&err, "scenario.seed", 5, 8);
        assert!(matches!(problem(&err), Problem::WrongType { .. }));
        let err = fails(&BASE.replace("\"RMB\"]", "3]"));
        assert_at(&err, "flight.route[1]", 9, 21);
        let err = fails(&BASE.replace("kind = \"route\"", "kind = \"tour\""));
        assert_at(&err, "flight.kind", 8, 8);
        assert!(err.to_string().contains("`survey`"), "{err}");
        let err = fails(&BASE.replace("seed = 7", "seed = -1"));
        assert_at(&err, "scenario.seed", 5, 8);
        let err = fails(&format!("{BASE}\n[render]\nsubframe_source = \"fast\"\n"));
        assert_at(&err, "render.subframe_source", 13, 19);
        assert!(err.to_string().contains("`warp`"), "{err}");
        assert!(err.to_string().contains("`render`"), "{err}");
    }

    #[test]
    fn out_of_range_after_parsing() {
        let err = fails(&format!("{BASE}tremor_amplitude_mm = 9\n"));
        assert_at(&err, "flight.tremor_amplitude_mm", 11, 23);
        assert!(err.to_string().contains("allowed 0 to 3"), "{err}");
        let err = fails(&format!("{BASE}\n[flight.breathing]\nrate_per_min = 100\n"));
        assert_at(&err, "flight.breathing.rate_per_min", 13, 16);
        let err = fails(&format!("{BASE}\n[render]\nsubframes = 0\n"));
        assert_at(&err, "render.subframes", 13, 13);
        let err = fails(&BASE.replace("name = \"t\"", "name = \"my run\""));
        assert_at(&err, "scenario.name", 4, 8);
        for name in ["run.", "nul", "COM1.x", "../x", "a/b", ".x", ""] {
            let err = fails(&BASE.replace("name = \"t\"", &format!("name = {name:?}")));
            assert_at(&err, "scenario.name", 4, 8);
        }
    }

    #[test]
    fn route_names_are_checked_for_spelling() {
        let err = fails(&BASE.replace("\"RMB\"]", "\"RBM\"]"));
        assert_at(&err, "flight.route[1]", 9, 21);
        assert!(err.to_string().contains("Boyden"), "{err}");
    }

    #[test]
    fn missing_and_future_schema() {
        let err = fails(&BASE.replace("schema = 1\n", "\n"));
        assert!(matches!(err, ScenarioError::MissingSchema { .. }), "{err}");
        assert_at(&err, "schema", 1, 1);
        let err = fails(&BASE.replace("schema = 1", "schema = 2"));
        assert!(
            matches!(err, ScenarioError::FutureSchema { found: 2, .. }),
            "{err}"
        );
        assert_at(&err, "schema", 1, 10);
        assert!(err.to_string().contains("upgrade"), "{err}");
        // A newer file's new sections do not hide that it is newer.
        let err = fails(&format!(
            "{}\n[cues]\nx = 1\n",
            BASE.replace("schema = 1", "schema = 3")
        ));
        assert!(
            matches!(err, ScenarioError::FutureSchema { found: 3, .. }),
            "{err}"
        );
        let err = fails(&BASE.replace("schema = 1", "schema = 0"));
        assert_at(&err, "schema", 1, 10);
        let err = fails(&BASE.replace("schema = 1", "schema = \"1\""));
        assert_at(&err, "schema", 1, 10);
    }

    #[test]
    fn tracker_sections_read_and_their_errors_are_located() {
        let s = parse(&format!(
            "{BASE}\n[tracker]\ntau = 0.5\nuse_depth = false\n\n[expect]\nsr5_min = 0.9\n"
        ))
        .expect("tracker and expect sections");
        assert_eq!(s.tracker.tau, 0.5);
        assert!(!s.tracker.use_depth);
        assert_eq!(s.expect.sr5_min, Some(0.9));
        for section in ["cues", "tracker", "expect"] {
            let err = fails(&format!("{BASE}\n[{section}]\nnot_a_key = 1\n"));
            assert!(
                problem(&err).to_string().contains("not_a_key"),
                "{section}: {err}"
            );
            assert_at(&err, &format!("{section}.not_a_key"), 13, 1);
        }
        let err = fails(&format!("{BASE}\n[expect]\nsr5_min = 1.5\n"));
        assert_at(&err, "expect.sr5_min", 13, 11);
        let err = fails(&format!("{BASE}\n[tracker]\ntau = -1.0\n"));
        assert_at(&err, "tracker.tau", 13, 7);
    }

    #[test]
    fn missing_key_points_at_its_table() {
        let err = fails(&BASE.replace("seed = 7\n", ""));
        assert_at(&err, "scenario.seed", 3, 1);
        assert!(matches!(problem(&err), Problem::MissingKey { .. }));
        let err = fails(&BASE.replace("kind = \"route\"\n", ""));
        assert_at(&err, "flight.kind", 7, 1);
        let err = fails(&format!(
            "{BASE}\n[[artifacts]]\nkind = \"noise\"\nstart_s = 1.0\n"
        ));
        assert_at(&err, "artifacts[0].duration_s", 12, 1);
        let err = fails("schema = 1\n[scenario]\nname = \"t\"\nseed = 1\n");
        assert_at(&err, "flight", 1, 1);
    }

    #[test]
    fn airway_path_and_overrides_conflict() {
        let err = fails(&format!(
            "{BASE}\n[airway]\npath = \"airways/p1\"\nscale = 0.9\n"
        ));
        assert_at(&err, "airway.scale", 14, 1);
        assert!(matches!(problem(&err), Problem::Conflict { .. }));
        let err = fails(&format!(
            "{BASE}\n[airway]\npath = \"p1\"\npreset = \"adult\"\n"
        ));
        assert_at(&err, "airway.path", 13, 1);
        let text = format!("{BASE}\n[airway]\npath = \"airways/p1\"\n");
        assert_eq!(
            parse(&text).expect("path alone").airway_source(),
            Ok(AirwaySource::Folder("airways/p1".into()))
        );
    }

    #[test]
    fn airway_overrides_are_checked_like_fields() {
        let err = fails(&format!("{BASE}\n[airway]\nsclae = 0.9\n"));
        assert_at(&err, "airway.sclae", 13, 1);
        assert!(err.to_string().contains("scale"), "{err}");
        let err = fails(&format!("{BASE}\n[airway]\nscale = \"big\"\n"));
        assert_at(&err, "airway.scale", 13, 9);
        let err = fails(&format!("{BASE}\n[airway]\nscale = 2.0\n"));
        assert_at(&err, "airway.scale", 13, 9);
        assert!(err.to_string().contains("0.6 to 1.3"), "{err}");
        let err = fails(&format!("{BASE}\n[airway]\npreset = 3\n"));
        assert_at(&err, "airway.preset", 13, 10);
        let err = fails(&format!("{BASE}\n[airway]\npreset = \"huge\"\n"));
        assert_at(&err, "airway.preset", 13, 10);
        // Wrong only because the preset's trachea is narrower (14.4 mm): still named.
        let err = fails(&format!(
            "{BASE}\n[airway]\npreset = \"small\"\nmin_diameter_mm = 15.0\n"
        ));
        assert_at(&err, "airway.min_diameter_mm", 14, 19);
    }

    #[test]
    fn bad_regions() {
        let event = "\n[[artifacts]]\nkind = \"mucus\"\nstart_s = 1.0\nduration_s = 1.0\n";
        let text = format!("{BASE}{event}{event}region = [0.6, 0.1, 0.4, 0.5]\n");
        let err = fails(&text);
        assert_at(&err, "artifacts[1].region", 21, 10);
        assert!(err.to_string().contains("u0 < u1"), "{err}");
        let err = fails(&format!("{BASE}{event}region = [0.1, 0.1, 0.4]\n"));
        assert_at(&err, "artifacts[0].region", 16, 10);
        let err = fails(&format!("{BASE}{event}region = [0.1, 0.1, 0.4, 1.5]\n"));
        assert_at(&err, "artifacts[0].region", 16, 10);
    }

    #[test]
    fn output_paths_cannot_escape() {
        for (path, reason) in [
            ("../elsewhere", ".."),
            ("/tmp/x", "absolute"),
            ("a/../../b", ".."),
            ("C:\\\\data", "\\"),
            ("~/data", "~"),
            ("sets/.. /x", "Windows drops"),
            ("sets/NUL", "device name"),
        ] {
            let err = fails(&format!("{BASE}\n[output]\nsubdir = \"{path}\"\n"));
            assert_at(&err, "output.subdir", 13, 10);
            assert!(matches!(problem(&err), Problem::UnsafePath { .. }), "{err}");
            assert!(err.to_string().contains(reason), "{err}");
        }
        let s = parse(&format!("{BASE}\n[output]\nsubdir = \"sets/run-1\"\n")).expect("inside");
        let dir = s.output.dataset_dir(Path::new("/data/out")).expect("joins");
        assert_eq!(dir, Path::new("/data/out/sets/run-1"));
    }

    #[test]
    fn combinations_across_sections() {
        let blur = "\n[[artifacts]]\nkind = \"motion_blur\"\nstart_s = 1.0\nduration_s = 1.0\n";
        let err = fails(&format!("{BASE}{blur}"));
        assert_at(&err, "render.subframes", 1, 1);
        parse(&format!(
            "{BASE}{blur}\n[render]\nsubframes = 8\nshutter_s = 0.05\n"
        ))
        .expect("blur with sub-frames");
        let err = fails(&format!("{BASE}\n[render]\nshutter_s = 0.1\n"));
        assert_at(&err, "render.shutter_s", 13, 13);
        // An event after the end of a 4 s flight would never happen.
        let late = "\n[[artifacts]]\nkind = \"noise\"\nstart_s = 5.0\nduration_s = 1.0\n";
        let err = fails(&format!("{BASE}{late}"));
        assert_at(&err, "artifacts[0].start_s", 14, 11);
        let err = fails(&format!("{BASE}frames = 60\n"));
        assert_at(&err, "flight.frames", 11, 1);
        assert!(matches!(problem(&err), Problem::Conflict { .. }));
        let err = fails(&format!("{BASE}\n[render]\nwidth = 128\n"));
        assert_at(&err, "render.height", 12, 2);
    }

    #[test]
    fn syntax_errors_are_located() {
        let err = fails(&BASE.replace("kind = \"route\"", "kind = \"route"));
        assert!(matches!(err, ScenarioError::Syntax { .. }), "{err}");
        let at = err.location().expect("located");
        assert_eq!(at.line, 8, "{err}");
        assert!(err.to_string().ends_with(FILE), "{err}");
        let err = fails(&format!("{BASE}seed = 8\n[scenario]\n"));
        assert!(matches!(err, ScenarioError::Syntax { .. }), "{err}");
    }

    #[test]
    fn round_trip_keeps_every_field() {
        let text = format!(
            "{}\
             survey_depth = \"lobar\"\n",
            BASE
        );
        // survey fields on a route are a conflict; the round trip below uses a full route.
        assert!(parse(&text).is_err());
        let full = format!(
            "{BASE}start_mm = 12.5\nroll_deg = -30\nlook_around_s = 1\n\
             [[flight.pauses]]\nstart_s = 1\nduration_s = 0.5\n\
             [[flight.withdrawals]]\nstart_s = 2\nto = \"Trachea\"\nthen = [\"LMB\"]\n\
             [[flight.wall_events]]\nkind = \"approach\"\nstart_s = 3\nduration_s = 0.5\n\
             distance_mm = 2\nside_deg = 45\n\
             [flight.breathing]\namplitude_mm = 3\n\
             [airway]\npreset = \"large\"\ncurvature = 0.05\nmax_generation = 12\n\
             [camera]\nmodel = \"fisheye\"\nwidth = 200\nheight = 180\nfx = 80\nfy = 81\n\
             cx = 99.5\ncy = 89.5\ndistortion = [0.01, 0.0, 0.0, 0.0]\nfps = 20\n\
             [[artifacts]]\nkind = \"bubbles\"\nrate_per_min = 3\nduration_s = 1\n\
             region = [0, 0, 0.5, 0.5]\n\
             [render]\nbackend = \"gpu\"\nwidth = 100\nheight = 90\nchannels = [\"rgb\", \"depth\"]\n\
             subframe_source = \"render\"\n\
             [output]\nsubdir = \"a/b\"\nfiles = [\"poses\"]\ndepth_format = \"png16\"\n\
             normals_format = \"png\"\nshard_chunk_frames = 7\n"
        );
        let s = parse(&full).expect("full scenario");
        let written = s.to_toml().expect("writes");
        let again = from_str(&written, "written.toml").unwrap_or_else(|e| panic!("{e}\n{written}"));
        assert_eq!(again, s);
        assert_eq!(
            again.to_toml().expect("writes again"),
            written,
            "stable text"
        );
        assert_eq!(s.render.subframe_source, SubframeSource::Render);
        assert_eq!(
            parse(BASE).expect("base").render.subframe_source,
            SubframeSource::Warp,
            "the default"
        );
        let cam = s.camera().expect("camera");
        assert_eq!((cam.width, cam.height), (100, 90));
        assert!((cam.fx - 40.0).abs() < 1e-12, "{}", cam.fx);
    }

    #[test]
    fn hostile_inputs_never_panic() {
        let quickstart = crate::library::list()[0].text;
        // Every truncation of a real file, at every character boundary.
        for (i, _) in quickstart.char_indices() {
            let _ = from_str(&quickstart[..i], "truncated.toml");
        }
        let nested = format!("schema = 1\nx = {}{}\n", "[".repeat(2000), "]".repeat(2000));
        for text in [
            "",
            "\u{feff}",
            "schema",
            "schema = 1",
            "schema = 99999999999999999999999",
            "schema = -9223372036854775808",
            "schema = 1.0",
            "schema = nan",
            "[schema]",
            "schema = 1\nairway = 3\n",
            "schema = 1\n[airway]\nscale = nan\n",
            "schema = 1\n[[scenario]]\n",
            "schema = 1\n[scenario]\nseed = 18446744073709551615\n",
            "schema = 1\n[flight]\nkind = \"route\"\nduration_s = inf\n",
            "\0\0\0",
            nested.as_str(),
        ] {
            let err = from_str(text, "hostile.toml").expect_err("refused");
            // Every refusal says where.
            assert!(err.location().is_some(), "{err}");
        }
    }
}
