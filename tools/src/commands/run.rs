//! `bronchosim run`: one scenario closed loop — fly, render, make cues, track, score.

use std::path::{Path, PathBuf};

use bronchosim_scenarios::cues::default_depth_output;
use bronchosim_scenarios::run::{RunOptions, RunProgress, run as run_closed_loop};
use bronchosim_tracker::cues::{DepthOutput, OnnxDepthParams, OnnxLandmarkParams};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use super::scenario_arg;
use crate::exit::{Classify as _, CliResult};

/// Arguments of `bronchosim run`.
#[derive(Args)]
pub struct RunArgs {
    /// Scenario: a TOML file, or the name of a bundled one. Default: the bundled `quickstart`.
    pub scenario: Option<String>,
    /// Output folder for gt.tum, est.tum, errors.csv, metrics.json and scenario.toml.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Leave the depth term (1 − NCC) out of the cost.
    #[arg(long)]
    pub no_depth: bool,
    /// Leave the landmark term out of the cost.
    #[arg(long)]
    pub no_landmarks: bool,
    /// Leave the centerline term out of the cost.
    #[arg(long)]
    pub no_centerline: bool,
    /// Never re-initialise after a failure (as PANS without recovery).
    #[arg(long)]
    pub no_reinit: bool,
    /// Depth from this ONNX model on the rendered frames instead of the scenario's depth cue
    /// (replaces the model of `[cues.onnx_depth]`, or adds one with the defaults: 378×378
    /// ImageNet-normalised RGB; see `--depth-output`). `bundled:depth-inverse-square` names the
    /// fixture compiled into bronchosim.
    #[arg(long, value_name = "FILE")]
    pub depth_model: Option<String>,
    /// What `--depth-model` outputs when the scenario has no `[cues.onnx_depth]`: `depth`
    /// (relative depth) or `disparity` (Depth-Anything-style inverse depth). Default: `depth`
    /// for `bundled:depth-inverse-square`, `disparity` for a model file.
    #[arg(long, value_name = "KIND", value_parser = ["depth", "disparity"])]
    pub depth_output: Option<String>,
    /// Landmarks from this ONNX model on clips of frames instead of the scenario's landmark
    /// cue (needs `--landmark-names`).
    #[arg(long, value_name = "FILE", requires = "landmark_names")]
    pub landmark_model: Option<String>,
    /// The JSON sidecar naming the landmark model's output rows (`["Trachea", "RMB", ...]`).
    #[arg(long, value_name = "FILE", requires = "landmark_model")]
    pub landmark_names: Option<String>,
    /// Replace the files of a non-empty output folder.
    #[arg(long)]
    pub force: bool,
}

/// A model path from the command line: relative to the working folder (the scenario's own paths
/// are relative to its file), `bundled:NAME` as it is.
fn cli_path(p: &str) -> PathBuf {
    if p.starts_with("bundled:") {
        return PathBuf::from(p);
    }
    std::path::absolute(p).unwrap_or_else(|_| PathBuf::from(p))
}

/// Runs `bronchosim run`; exits 1 when the scenario's `[expect]` bounds are missed.
pub fn run(args: &RunArgs) -> CliResult {
    let (mut scenario, scenario_dir) = scenario_arg::resolve(args.scenario.as_deref())?;
    if let Some(model) = &args.depth_model {
        let output = match args.depth_output.as_deref() {
            Some("depth") => DepthOutput::Depth,
            Some(_) => DepthOutput::Disparity,
            None => default_depth_output(Path::new(model)),
        };
        let params = scenario
            .cues
            .onnx_depth
            .get_or_insert_with(|| OnnxDepthParams {
                output,
                ..OnnxDepthParams::new(cli_path(model))
            });
        params.model = cli_path(model);
    }
    if let (Some(model), Some(names)) = (&args.landmark_model, &args.landmark_names) {
        let params = scenario
            .cues
            .onnx_landmarks
            .get_or_insert_with(|| OnnxLandmarkParams::new(cli_path(model), cli_path(names)));
        params.model = cli_path(model);
        params.names = cli_path(names);
    }
    let options = RunOptions {
        no_depth: args.no_depth,
        no_landmarks: args.no_landmarks,
        no_centerline: args.no_centerline,
        no_reinit: args.no_reinit,
        force: args.force,
        scenario_dir,
    };
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template(
            "{msg:>10} [{bar:40}] {pos}/{len} frames  {per_sec}  ETA {eta}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_message("preparing");
    let progress = |p: RunProgress| match p {
        RunProgress::Preparing => bar.set_message("preparing"),
        RunProgress::Frames { done, total } => {
            bar.set_length(total as u64);
            bar.set_position(done as u64);
            bar.set_message("tracking");
        }
    };
    let result = run_closed_loop(&scenario, &args.out, &options, &progress);
    bar.finish_and_clear();
    let summary = match result {
        Ok(s) => s,
        Err(e) if e.is_bad_input() => return Err(e).bad_input(),
        Err(e) => return Err(e).failed(),
    };
    let r = &summary.report;
    let recovered = r.recovery_frames.iter().flatten().count();
    println!(
        "{}: {} frames, ATE {:.2} ± {:.2} mm (RMSE {:.2}), SR-5 {:.1} %, SR-10 {:.1} %, \
         orientation {:.1}°",
        r.scenario,
        r.frames,
        r.ate_mean_mm,
        r.ate_std_mm,
        r.ate_rmse_mm,
        100.0 * r.sr5,
        100.0 * r.sr10,
        r.angle_mean_deg
    );
    if let Some(f) = &r.filtered {
        println!(
            "  non-degraded frames ({}): ATE {:.2} mm, SR-5 {:.1} %, SR-10 {:.1} %",
            f.frames,
            f.ate_mean_mm,
            100.0 * f.sr5,
            100.0 * f.sr10
        );
    }
    println!(
        "  degraded frames {}, re-initialisations {}, recovered {}/{} degradation events \
         (frames: {})",
        r.degraded_frames,
        r.reinit_count,
        recovered,
        r.recovery_frames.len(),
        r.recovery_frames
            .iter()
            .map(|f| f.map_or_else(|| "never".to_owned(), |n| n.to_string()))
            .collect::<Vec<_>>()
            .join(", ")
    );
    println!(
        "  tracking {:.1} ms/frame median ({:.1} p95), {:.0} cost evaluations/frame; cues on {} \
         clean frames: depth AbsRel {}, landmark F1 {} (all frames: {}, {})",
        r.ms_per_frame.median,
        r.ms_per_frame.p95,
        r.evaluations_per_frame.median,
        r.cue_quality.clean_frames,
        r.cue_quality
            .depth_absrel
            .map_or_else(|| "n/a".to_owned(), |v| format!("{v:.3}")),
        r.cue_quality
            .landmark_f1
            .map_or_else(|| "n/a".to_owned(), |v| format!("{v:.3}")),
        r.cue_quality
            .depth_absrel_all
            .map_or_else(|| "n/a".to_owned(), |v| format!("{v:.3}")),
        r.cue_quality
            .landmark_f1_all
            .map_or_else(|| "n/a".to_owned(), |v| format!("{v:.3}")),
    );
    println!("  -> {}", summary.out_dir.display());
    if !r.expect_missed.is_empty() {
        let misses: Vec<String> = r
            .expect_missed
            .iter()
            .map(|m| format!("expect.{} {} but got {}", m.field, m.bound, m.observed))
            .collect();
        return Err(anyhow::anyhow!(
            "the run missed its expectations: {}",
            misses.join("; ")
        ))
        .failed();
    }
    Ok(())
}
