//! Why a scenario could not be read: every message names the file, line, column and field, says
//! what is allowed, and puts the file path last.

use std::fmt;

/// Where in a scenario file a problem is.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Location {
    /// The file, as given to [`crate::load`] or as `path_for_messages` to [`crate::from_str`].
    pub file: String,
    /// 1-based line.
    pub line: usize,
    /// 1-based column, in characters.
    pub column: usize,
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "line {}, column {}: {}",
            self.line, self.column, self.file
        )
    }
}

/// What is wrong with one field, before it is placed in a file. Field paths are dotted from the
/// top of the file: `flight.tremor_amplitude_mm`, `artifacts[2].region`.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum Problem {
    /// A key the schema does not have.
    #[error("unknown key `{field}`: allowed {allowed}")]
    UnknownKey {
        /// The unknown key's path.
        field: String,
        /// The keys allowed in its table.
        allowed: String,
    },
    /// A required key that is absent.
    #[error("missing key `{field}`: {hint}")]
    MissingKey {
        /// The missing key's path.
        field: String,
        /// What to write there.
        hint: String,
    },
    /// A value of the wrong type, or a name that is not one of the allowed ones.
    #[error("`{field}` has the wrong type or value: {message}")]
    WrongType {
        /// The field's path.
        field: String,
        /// What was found and what is expected (from the parser).
        message: String,
    },
    /// A value outside its allowed range or set.
    #[error("`{field}` = {value} is not allowed: allowed {allowed}")]
    OutOfRange {
        /// The field's path.
        field: String,
        /// The rejected value, as written.
        value: String,
        /// What is allowed.
        allowed: String,
    },
    /// Two fields that cannot be given together.
    #[error("`{field}` cannot be combined with `{other}`: {reason}")]
    Conflict {
        /// The rejected field's path.
        field: String,
        /// The field it conflicts with.
        other: String,
        /// Why, and what to do instead.
        reason: String,
    },
    /// An output-relative path that could reach outside the output folder.
    #[error(
        "`{field}` = {value} could write outside the output folder ({reason}): allowed a \
         relative path inside the output folder, without `..`"
    )]
    UnsafePath {
        /// The field's path.
        field: String,
        /// The rejected path, quoted.
        value: String,
        /// What makes it unsafe.
        reason: String,
    },
}

impl Problem {
    /// The path of the field the problem is about.
    pub fn field(&self) -> &str {
        match self {
            Problem::UnknownKey { field, .. }
            | Problem::MissingKey { field, .. }
            | Problem::WrongType { field, .. }
            | Problem::OutOfRange { field, .. }
            | Problem::Conflict { field, .. }
            | Problem::UnsafePath { field, .. } => field,
        }
    }
}

/// Why a scenario could not be loaded, checked, written or found.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The file could not be read.
    #[error("cannot read scenario file ({source}): {path}")]
    Io {
        /// The underlying error.
        source: std::io::Error,
        /// The file.
        path: String,
    },
    /// The text is not valid TOML.
    #[error("not valid TOML: {message} (near `{field}`), at {at}")]
    Syntax {
        /// The TOML parser's description.
        message: String,
        /// The field nearest the error (`` for the top of the file).
        field: String,
        /// Where.
        at: Location,
    },
    /// The file has no `schema` key.
    #[error(
        "missing key `schema`: every scenario file starts with `schema = {supported}`, the \
         version this bronchosim reads, at {at}"
    )]
    MissingSchema {
        /// The schema version this build reads.
        supported: u32,
        /// Where (the top of the file).
        at: Location,
    },
    /// The file is written for a newer schema than this build reads.
    #[error(
        "`schema` = {found} is newer than this bronchosim reads: allowed schema {supported}; \
         upgrade bronchosim to read this file, at {at}"
    )]
    FutureSchema {
        /// The version in the file.
        found: i64,
        /// The version this build reads.
        supported: u32,
        /// Where.
        at: Location,
    },
    /// A field is unknown, missing, mistyped, out of range, in conflict or unsafe.
    #[error("{problem}, at {at}")]
    Field {
        /// What is wrong.
        problem: Problem,
        /// Where.
        at: Location,
    },
    /// The scenario could not be written as TOML.
    #[error("cannot write the scenario as TOML: {message}")]
    Serialize {
        /// The serializer's description.
        message: String,
    },
    /// A name that is not in the bundled library.
    #[error("no scenario `{name}` in the bundled library: allowed {allowed}")]
    NotInLibrary {
        /// The name asked for.
        name: String,
        /// The names the library has.
        allowed: String,
    },
}

impl ScenarioError {
    /// Where in the file the problem is, for errors about the file's content.
    pub fn location(&self) -> Option<&Location> {
        match self {
            ScenarioError::Syntax { at, .. }
            | ScenarioError::MissingSchema { at, .. }
            | ScenarioError::FutureSchema { at, .. }
            | ScenarioError::Field { at, .. } => Some(at),
            ScenarioError::Io { .. }
            | ScenarioError::Serialize { .. }
            | ScenarioError::NotInLibrary { .. } => None,
        }
    }

    /// The path of the field the error is about, for errors about the file's content.
    pub fn field(&self) -> Option<&str> {
        match self {
            ScenarioError::Syntax { field, .. } => Some(field),
            ScenarioError::MissingSchema { .. } | ScenarioError::FutureSchema { .. } => {
                Some("schema")
            }
            ScenarioError::Field { problem, .. } => Some(problem.field()),
            ScenarioError::Io { .. }
            | ScenarioError::Serialize { .. }
            | ScenarioError::NotInLibrary { .. } => None,
        }
    }
}
