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
    /// The message for the terminal: the error and its causes joined by `: `, leaving out a
    /// cause whose text is already there (library errors often quote their source, and
    /// `anyhow`'s `{:#}` would print it a second time).
    pub fn message(&self) -> String {
        let mut text = self.error.to_string();
        for cause in self.error.chain().skip(1) {
            let cause = cause.to_string();
            if !text.contains(&cause) {
                text.push_str(": ");
                text.push_str(&cause);
            }
        }
        text
    }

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

#[cfg(test)]
mod tests {
    use super::*;

    /// A library error that quotes its source in its own message.
    #[derive(Debug)]
    struct Quoting {
        source: std::io::Error,
    }

    impl fmt::Display for Quoting {
        fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            write!(f, "cannot read scenario file ({}): a.toml", self.source)
        }
    }

    impl std::error::Error for Quoting {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            Some(&self.source)
        }
    }

    #[test]
    fn a_quoted_cause_is_printed_once_and_a_new_one_is_kept() {
        let io = || std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        let quoted: CliResult = Err(Quoting { source: io() }).bad_input();
        let e = quoted.expect_err("an error");
        assert_eq!(
            e.message(),
            "cannot read scenario file (no such file): a.toml"
        );
        assert_eq!(e.kind, Kind::BadInput);
        let wrapped: CliResult = Err(anyhow::Error::new(io()).context("--gt x.tum")).failed();
        assert_eq!(
            wrapped.expect_err("an error").message(),
            "--gt x.tum: no such file"
        );
    }
}
