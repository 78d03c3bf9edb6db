//! The `[SCENARIO]` argument shared by `generate` and `run`: a TOML file, or the name of a
//! bundled scenario, or nothing for the built-in default.

use std::path::{Path, PathBuf};

use bronchosim_scenarios::{Scenario, library};

use crate::exit::{Classify as _, CliResult};

/// Reads the scenario named on the command line, and the folder its relative paths start from.
pub fn resolve(arg: Option<&str>) -> CliResult<(Scenario, PathBuf)> {
    let name = arg.unwrap_or(library::DEFAULT);
    let path = Path::new(name);
    let looks_like_file = name.ends_with(".toml") || name.contains('/') || path.is_file();
    if looks_like_file {
        let scenario = bronchosim_scenarios::load(path).bad_input()?;
        let dir = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .map_or_else(|| PathBuf::from("."), Path::to_path_buf);
        return Ok((scenario, dir));
    }
    if library::entry(name).is_none() {
        let names: Vec<&str> = library::list().iter().map(|e| e.name).collect();
        return Err(anyhow::anyhow!(
            "no scenario file or bundled scenario called `{name}`: give a .toml file or one of {}",
            names.join(", ")
        ))
        .bad_input();
    }
    let scenario = library::get(name).bad_input()?;
    Ok((scenario, PathBuf::from(".")))
}
