//! `bronchosim scenarios`: list the bundled scenario library and check scenario files.

use std::path::PathBuf;

use bronchosim_scenarios::library;
use clap::{Args, Subcommand};

use crate::exit::{Classify as _, CliResult};

/// Arguments of `bronchosim scenarios`.
#[derive(Args)]
pub struct ScenariosArgs {
    /// What to do with scenarios.
    #[command(subcommand)]
    pub action: ScenariosAction,
}

/// The actions of `bronchosim scenarios`.
#[derive(Subcommand)]
pub enum ScenariosAction {
    /// List the bundled scenarios, one a line: the name and what it is for (the first line of
    /// the file's header comment).
    ///
    /// Example: bronchosim scenarios list
    List,
    /// Read and validate a scenario file: prints OK and a one-line summary, or the error with
    /// its file, line and column (exit 2).
    ///
    /// Example: bronchosim scenarios check my-scenario.toml
    Check {
        /// The scenario file to check.
        #[arg(value_name = "FILE")]
        file: PathBuf,
    },
}

/// Runs `bronchosim scenarios`.
pub fn run(args: &ScenariosArgs) -> CliResult {
    match &args.action {
        ScenariosAction::List => {
            let width = library::list()
                .iter()
                .map(|e| e.name.len())
                .max()
                .unwrap_or(0);
            for entry in library::list() {
                println!("{:<width$}  {}", entry.name, entry.summary());
            }
            Ok(())
        }
        ScenariosAction::Check { file } => {
            let scenario = bronchosim_scenarios::load(file).bad_input()?;
            println!(
                "OK {}: {} ({:?} flight, seed {}): {}",
                file.display(),
                scenario.scenario.name,
                scenario.flight.kind,
                scenario.scenario.seed,
                scenario.scenario.description
            );
            Ok(())
        }
    }
}
