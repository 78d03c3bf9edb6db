//! `bronchosim generate`: a scenario → a training-set folder.

use std::path::{Path, PathBuf};
use std::time::Instant;

use bronchosim::dataset::Shard;
use bronchosim_scenarios::generate::{GenerateOptions, Progress, generate};
use bronchosim_scenarios::render::Backend;
use clap::{Args, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};

use super::scenario_arg;
use crate::exit::{Classify as _, CliResult};

/// Renderer choice on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum BackendArg {
    /// The CPU reference ray caster.
    Cpu,
    /// The wgpu renderer (falls back to the CPU, saying so, without an adapter or the `gpu`
    /// build feature).
    Gpu,
}

/// Arguments of `bronchosim generate`.
#[derive(Args)]
pub struct GenerateArgs {
    /// Scenario: a TOML file, or the name of a bundled one (`bronchosim scenarios list`).
    /// Default: the bundled `quickstart`.
    pub scenario: Option<String>,
    /// Output folder; the dataset goes here (or into `[output] subdir` inside it).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Renderer, overriding the scenario's `[render] backend`.
    #[arg(long, value_enum)]
    pub backend: Option<BackendArg>,
    /// Do only shard i of N (`--shard 0/4`; N from 1 to 100000, 0 ≤ i < N): frames go to
    /// shards in contiguous chunks of
    /// `[output] shard_chunk_frames`, round robin (whole patients when there are several).
    /// Join the shard folders with `bronchosim merge`.
    #[arg(long, value_name = "i/N")]
    pub shard: Option<String>,
    /// Finish an interrupted job in --out: frames already written are kept, the rest made; the
    /// result is byte-identical to an uninterrupted run.
    #[arg(long, conflicts_with = "force")]
    pub resume: bool,
    /// Replace the dataset files of a non-empty output folder (other files are left alone).
    #[arg(long)]
    pub force: bool,
}

/// The scenario argument as a file path, when it names a file rather than a bundled scenario.
fn scenario_file(arg: Option<&str>) -> Option<&Path> {
    let path = Path::new(arg?);
    path.is_file().then_some(path)
}

/// Runs `bronchosim generate`.
pub fn run(args: &GenerateArgs) -> CliResult {
    let (scenario, scenario_dir) = scenario_arg::resolve(args.scenario.as_deref())?;
    let shard: Shard = match &args.shard {
        Some(s) => s.parse().bad_input()?,
        None => Shard::WHOLE,
    };
    let options = GenerateOptions {
        shard,
        resume: args.resume,
        force: args.force,
        backend: args.backend.map(|b| match b {
            BackendArg::Cpu => Backend::Cpu,
            BackendArg::Gpu => Backend::Gpu,
        }),
        scenario_dir,
    };
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template(
            "{msg:>12} [{bar:40}] {pos}/{len} frames  {per_sec}  ETA {eta}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_message("preparing");
    let started = Instant::now();
    let progress = |p: Progress| match p {
        Progress::Preparing { patient } => {
            bar.set_message(format!("patient {patient}"));
        }
        Progress::Frames { done, total } => {
            bar.set_length(total as u64);
            bar.set_position(done as u64);
            bar.set_message("rendering");
        }
        Progress::Finishing => bar.set_message("manifest"),
    };
    let result = generate(&scenario, &args.out, &options, &progress);
    bar.finish_and_clear();
    let summary = match result {
        Ok(s) => s,
        Err(e) if e.is_bad_input() => {
            // Planning errors meet the airway after the file was read: point at the line too.
            let at = scenario_file(args.scenario.as_deref()).and_then(|path| {
                let field = e.scenario_field()?;
                let text = std::fs::read_to_string(path).ok()?;
                bronchosim_scenarios::locate_field(&text, &path.display().to_string(), &field)
            });
            return match at {
                // Scenario errors end with their place: `…, line 16, column 12: file.toml`.
                Some(at) => Err(anyhow::anyhow!("{e}, {at}")).bad_input(),
                None => Err(e).bad_input(),
            };
        }
        Err(e) => return Err(e).failed(),
    };
    if let Some(why) = &summary.fallback {
        eprintln!("warning: GPU renderer unavailable ({why}); used the CPU renderer");
    }
    let seconds = started.elapsed().as_secs_f64();
    let new_frames = summary.frames - summary.resumed_frames;
    println!(
        "wrote {} frames ({} resumed, {} degraded) of scenario `{}`{} with the {:?} renderer in \
         {seconds:.1} s ({:.1} frames/s; the frames alone {:.1} s, {:.1} frames/s) -> {}",
        summary.frames,
        summary.resumed_frames,
        summary.degraded_frames,
        scenario.scenario.name,
        if shard.is_whole() {
            String::new()
        } else {
            format!(" (shard {shard})")
        },
        summary.backend,
        new_frames as f64 / seconds.max(1e-9),
        summary.frames_s,
        new_frames as f64 / summary.frames_s.max(1e-9),
        summary.dataset_dir.display()
    );
    if new_frames > 0 {
        let t = &summary.times;
        let per = |ms: f64| ms / new_frames as f64;
        println!(
            "  CPU ms per frame: render {:.1}, sub-frames {:.1}, artifacts {:.1}, labels {:.1}, \
             encode {:.1}, write {:.1}",
            per(t.render_ms),
            per(t.blur_ms),
            per(t.artifacts_ms),
            per(t.labels_ms),
            per(t.encode_ms),
            per(t.write_ms)
        );
    }
    Ok(())
}
