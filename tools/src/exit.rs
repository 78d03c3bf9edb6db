//! Exit codes and the error type every command returns.
//!
//! 0 = success, 1 = the job ran but failed (e.g. an expectation was missed), 2 = bad input or
//! usage. Library errors are classified once, where the command knows what they mean.

use std::fmt;
use std::process::ExitCode;

/// What went wrong, for the exit code.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// Bad input or usage: exit 2.
    BadInput,
    /// The job failed: exit 1.
    Failed,
}

/// A command's error: an `anyhow` chain plus what kind of failure it is.
pub struct CliError {
    /// Exit-code class.
    pub kind: Kind,
    /// The error chain, printed with `{:#}`.
    pub error: anyhow::Error,
}

impl fmt::Debug for CliError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}: {:#}", self.kind, self.error)
    }
}

impl CliError {
    /// The process exit code for this error.
    pub fn exit_code(&self) -> ExitCode {
        match self.kind {
            Kind::BadInput => ExitCode::from(2),
            Kind::Failed => ExitCode::from(1),
        }
    }
}

/// Result of a command.
pub type CliResult<T = ()> = Result<T, CliError>;

/// Classifies an error as bad input (exit 2) or a failed job (exit 1).
pub trait Classify<T> {
    /// The error is the user's input (a file, a flag, a parameter): exit 2.
    fn bad_input(self) -> CliResult<T>;
    /// The error is the job failing: exit 1.
    fn failed(self) -> CliResult<T>;
}

impl<T, E: Into<anyhow::Error>> Classify<T> for Result<T, E> {
    fn bad_input(self) -> CliResult<T> {
        self.map_err(|e| CliError {
            kind: Kind::BadInput,
            error: e.into(),
        })
    }

    fn failed(self) -> CliResult<T> {
        self.map_err(|e| CliError {
            kind: Kind::Failed,
            error: e.into(),
        })
    }
}
