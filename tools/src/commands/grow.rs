//! `bronchosim grow`: seed → tree → mesh → airway folder.

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use bronchosim::airway::Airway;
use bronchosim::anatomy::{self, TreeParams};
use bronchosim::mesh::{self, MeshParams};
use clap::Args;

use crate::exit::{Classify as _, CliResult};
use crate::output::Staged;

/// Arguments of `bronchosim grow`.
#[derive(Args)]
pub struct GrowArgs {
    /// Seed of the synthetic patient; the same seed gives byte-identical files.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Anatomy preset to start from: adult, small (scale 0.8) or large (scale 1.15).
    #[arg(long, default_value = "adult")]
    pub preset: String,
    /// TOML file of TreeParams fields that override the preset (e.g. `min_diameter_mm = 3.0`).
    /// Unknown keys are errors.
    #[arg(long, value_name = "FILE.toml")]
    pub params: Option<PathBuf>,
    /// Output folder for airway.json, airway.glb, airway.ply and morphometry.json.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Replace the files of a non-empty output folder.
    #[arg(long)]
    pub force: bool,
}

/// Reads the preset, then overlays the keys of a TOML file onto it.
pub fn resolve_params(preset: &str, file: Option<&Path>) -> CliResult<TreeParams> {
    let base = TreeParams::preset(preset).bad_input()?;
    let Some(path) = file else {
        base.validate().bad_input()?;
        return Ok(base);
    };
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("--params: cannot read tree parameters: {}", path.display()))
        .bad_input()?;
    bronchosim_scenarios::airway::params_file(preset, &text, &path.display().to_string())
        .context("--params")
        .bad_input()
}

/// Runs `bronchosim grow`.
pub fn run(args: &GrowArgs) -> CliResult {
    let params = resolve_params(&args.preset, args.params.as_deref())?;
    let staged = Staged::new(&args.out, args.force).bad_input()?;
    let started = std::time::Instant::now();
    let tree = anatomy::grow(&params, args.seed).bad_input()?;
    let mesh = mesh::build(&tree, &MeshParams::default()).failed()?;
    let airway = Airway::new(tree, mesh).failed()?;
    airway.save(staged.dir()).failed()?;
    let morphometry = anatomy::morphometry(airway.tree());
    let json = serde_json::to_string_pretty(&morphometry)
        .context("cannot serialise morphometry")
        .failed()?;
    std::fs::write(staged.dir().join("morphometry.json"), json + "\n")
        .context("cannot write morphometry.json")
        .failed()?;
    let out = staged.commit().failed()?;
    println!("{}", morphometry.to_table());
    println!(
        "grew {} branches, {} triangles in {:.2} s -> {}",
        airway.tree().branches.len(),
        airway.mesh().triangle_count(),
        started.elapsed().as_secs_f64(),
        out.display()
    );
    Ok(())
}
