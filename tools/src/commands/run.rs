//! `bronchosim run`: one scenario closed loop — fly, render, make cues, track, score.

use std::path::{Path, PathBuf};

use bronchosim_scenarios::Problem;
use bronchosim_scenarios::cues::default_depth_output;
use bronchosim_scenarios::run::{RunError, RunOptions, RunProgress, run as run_closed_loop};
use bronchosim_tracker::cues::{DepthOutput, OnnxDepthParams, OnnxLandmarkParams};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use super::scenario_arg;
use crate::exit::{Classify as _, CliError, CliResult, Kind};

/// Arguments of `bronchosim run`.
#[derive(Args)]
pub struct RunArgs {
    /// Scenario: a TOML file, or the name of a bundled one. Default: the bundled `quickstart`.
    /// A scenario with `patients` > 1 is flown for one patient (see --patient).
    pub scenario: Option<String>,
    /// Which patient of a multi-patient scenario to fly, from 0 to `patients` − 1: the same
    /// airway, flight and seed as `generate`'s `patient_NNN` folder.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub patient: usize,
    /// Output folder for gt.tum, est.tum, errors.csv, metrics.json and scenario.toml.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Leave the depth term (1 − NCC) out of the cost. At least one term must stay: the
    /// three --no-* term flags together (or with the scenario's own `[tracker] use_*`) are
    /// refused.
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
    /// for `bundled:depth-inverse-square`, `disparity` for a model file. Needs --depth-model.
    #[arg(long, value_name = "KIND", value_parser = ["depth", "disparity"], requires = "depth_model")]
    pub depth_output: Option<String>,
    /// Input size of --depth-model, WIDTHxHEIGHT pixels (frames are resized to it), in place
    /// of the scenario's `[cues.onnx_depth] input_width` and `input_height`. Default: the
    /// scenario's, or 378x378 when it has no `[cues.onnx_depth]`. Needs --depth-model.
    #[arg(long, value_name = "WxH", value_parser = super::track::parse_size, requires = "depth_model")]
    pub depth_input: Option<(u32, u32)>,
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

/// The flags of `run` that replace a scenario field, for messages: what the user typed is
/// what the message names.
fn flag_for_field(args: &RunArgs, field: &str) -> Option<&'static str> {
    if args.depth_input.is_some()
        && matches!(
            field,
            "cues.onnx_depth.input_width" | "cues.onnx_depth.input_height"
        )
    {
        return Some("--depth-input");
    }
    if args.depth_model.is_some() && field.starts_with("cues.onnx_depth") {
        return Some("--depth-model");
    }
    if args.landmark_model.is_some() && field == "cues.onnx_landmarks.names" {
        return Some("--landmark-names");
    }
    if args.landmark_model.is_some() && field.starts_with("cues.onnx_landmarks") {
        return Some("--landmark-model");
    }
    None
}

/// Classifies a run's error, naming the command line's flag where one set what went wrong.
fn flag_error(args: &RunArgs, e: RunError) -> CliError {
    let bad = e.is_bad_input();
    let named = |flag: &str, field: &str, message: String| {
        anyhow::anyhow!("{flag} (in place of the scenario's `{field}`): {message}")
    };
    let error = match &e {
        RunError::Patient { patient, .. } => {
            // The message starts with the patient; the flag takes its place.
            let text = e.to_string();
            let rest = text
                .strip_prefix(&format!("patient {patient}: "))
                .unwrap_or(&text);
            anyhow::anyhow!("--patient {patient}: {rest}")
        }
        RunError::Scenario(p) => match flag_for_field(args, p.field()) {
            Some(flag) => {
                let message = match p {
                    Problem::WrongType { message, .. } => message.clone(),
                    other => other.to_string(),
                };
                named(flag, p.field(), message)
            }
            None => anyhow::Error::new(e),
        },
        RunError::BrokenModel { field, .. } => match flag_for_field(args, field) {
            // The message starts with the field; the flag takes its place.
            Some(flag) => {
                let text = e.to_string();
                let rest = text.strip_prefix(&format!("`{field}`: ")).unwrap_or(&text);
                named(flag, field, rest.to_owned())
            }
            None => anyhow::Error::new(e),
        },
        RunError::Params { message, .. } => {
            let flags: Vec<&str> = [
                (args.no_depth, "--no-depth"),
                (args.no_landmarks, "--no-landmarks"),
                (args.no_centerline, "--no-centerline"),
                (args.no_reinit, "--no-reinit"),
            ]
            .into_iter()
            .filter_map(|(on, flag)| on.then_some(flag))
            .collect();
            if flags.is_empty() {
                anyhow::Error::new(e)
            } else {
                anyhow::anyhow!(
                    "{}: {message} (these flags switch terms of the scenario's [tracker] off; \
                     at least one cost term must stay on)",
                    flags.join(" ")
                )
            }
        }
        _ => anyhow::Error::new(e),
    };
    CliError {
        kind: if bad { Kind::BadInput } else { Kind::Failed },
        error,
    }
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
        if let Some((width, height)) = args.depth_input {
            (params.input_width, params.input_height) = (width, height);
        }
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
        patient: args.patient,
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
    if scenario.scenario.patients > 1 && args.patient < scenario.scenario.patients as usize {
        eprintln!(
            "note: the scenario has {} patients; flying patient {} (pass --patient N for \
             another; `generate` writes every patient)",
            scenario.scenario.patients, args.patient
        );
    }
    let result = run_closed_loop(&scenario, &args.out, &options, &progress);
    bar.finish_and_clear();
    let summary = match result {
        Ok(s) => s,
        Err(e) => return Err(flag_error(args, e)),
    };
    let r = &summary.report;
    let recovered = r.recovery_frames.iter().flatten().count();
    if r.failed_frames > 0 {
        // Failed frames hold the previous estimate; on a short or slow flight that can look
        // like good tracking, so the count and the reason come before the figures.
        eprintln!(
            "warning: {} of {} frames failed ({} with a cue error{}, {} with the cost above \
             tau); each holds the previous frame's pose and counts in ATE and SR below",
            r.failed_frames,
            r.frames,
            r.cue_errors,
            r.first_cue_error
                .as_deref()
                .map_or_else(String::new, |e| format!("; first, {e}")),
            r.failed_frames.saturating_sub(r.cue_errors),
        );
    }
    println!(
        "{}: {} frames (failed ones included, at their held pose), ATE {:.2} ± {:.2} mm \
         (RMSE {:.2}), SR-5 {:.1} %, SR-10 {:.1} %, orientation {:.1}°",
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
    let recovery = if r.recovery_frames.is_empty() {
        "no degradation events".to_owned()
    } else {
        format!(
            "recovered {recovered}/{} degradation events (frames: {})",
            r.recovery_frames.len(),
            r.recovery_frames
                .iter()
                .map(|f| f.map_or_else(|| "never".to_owned(), |n| n.to_string()))
                .collect::<Vec<_>>()
                .join(", ")
        )
    };
    println!(
        "  failed frames {}, degraded frames {}, re-initialisations {}, {recovery}",
        r.failed_frames, r.degraded_frames, r.reinit_count,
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
