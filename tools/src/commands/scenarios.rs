//! `bronchosim scenarios`: list the bundled scenario library and check scenario files.

use bronchosim_scenarios::library;
use clap::{Args, Subcommand};

use super::scenario_arg;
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
    /// Read and validate a scenario file (or a bundled scenario by name), and the files it
    /// names: the `[airway] path` folder is loaded, ONNX model and names files must exist.
    /// Prints OK and a one-line summary, or the error with its file, line and column (exit 2).
    ///
    /// Example: bronchosim scenarios check my-scenario.toml
    Check {
        /// The scenario file to check, or the name of a bundled scenario.
        #[arg(value_name = "FILE|NAME")]
        file: String,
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
            let (scenario, dir) = scenario_arg::resolve(Some(file))?;
            bronchosim_scenarios::airway::check_folder(&scenario.airway, &dir)
                .map_err(|e| anyhow::anyhow!("{e}: {file}"))
                .bad_input()?;
            bronchosim_scenarios::cues::check_files(&scenario.cues, &dir)
                .map_err(|e| anyhow::anyhow!("{e}: {file}"))
                .bad_input()?;
            let description = scenario.scenario.description.trim();
            println!(
                "OK {file}: {} ({:?} flight, seed {}{}){}",
                scenario.scenario.name,
                scenario.flight.kind,
                scenario.scenario.seed,
                if scenario.scenario.patients > 1 {
                    format!(", {} patients", scenario.scenario.patients)
                } else {
                    String::new()
                },
                if description.is_empty() {
                    String::new()
                } else {
                    format!(": {description}")
                }
            );
            Ok(())
        }
    }
}
