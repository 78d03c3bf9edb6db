//! `bronchosim track`: track a recorded video (a folder of PNG/JPEG frames) through an airway
//! with cues from ONNX models, and write what shows whether the tracker locks on.

use std::path::PathBuf;

use bronchosim_scenarios::cues::default_depth_output;
use bronchosim_scenarios::track::{Recording, TrackInputs, TrackProgress};
use bronchosim_tracker::cues::{
    CueParamError, CueSource, DepthOutput, OnnxDepthParams, OnnxLandmarkParams,
};
use clap::{Args, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};

use crate::exit::{Classify as _, CliResult};

/// Arguments of `bronchosim track`.
#[derive(Args)]
pub struct TrackArgs {
    /// Airway folder of the patient (airway.json + airway.ply, as `bronchosim grow` and
    /// `bronchosim generate` write them; a real patient's airway segmented from CT works the
    /// same).
    #[arg(long, value_name = "DIR")]
    pub airway: PathBuf,
    /// Folder of the video's frames: *.png, *.jpg or *.jpeg, tracked in file-name order (zero-pad
    /// the numbers: 000010.png after 000009.png). Every frame must have camera.json's size.
    #[arg(long, value_name = "DIR")]
    pub frames: PathBuf,
    /// camera.json of the bronchoscope (model, size, intrinsics, distortion, fps, near/far).
    /// Without --timestamps, frame i is at i / fps seconds.
    #[arg(long, value_name = "FILE")]
    pub camera: PathBuf,
    /// Pose of the first frame, world_from_camera as "tx ty tz qx qy qz qw" (CT/LPS mm, unit
    /// quaternion, TUM order), inside the airway. For a generated dataset: the first line of
    /// poses.tum without its time. Example: --init "-8.7 -13.6 60 1 0 0 0".
    #[arg(long, value_name = "POSE", allow_hyphen_values = true)]
    pub init: String,
    /// Depth network, ONNX: one input f32 [1, 3, H, W] (ImageNet-normalised RGB), one output
    /// [1, 1, h, w], [1, h, w] or [h, w] of relative depth or disparity (see --depth-output).
    /// `bundled:depth-inverse-square` names the depth-from-brightness model built into
    /// bronchosim (output `depth`).
    #[arg(long, value_name = "FILE")]
    pub depth_model: PathBuf,
    /// Input size of the depth network, WIDTHxHEIGHT pixels (frames are resized to it).
    #[arg(long, value_name = "WxH", default_value = "378x378", value_parser = parse_size)]
    pub depth_input: (u32, u32),
    /// What the depth network outputs: `disparity` (affine in 1/depth, as Depth-Anything-style
    /// models) or `depth` (affine in depth). Default: `depth` for `bundled:depth-inverse-square`,
    /// `disparity` for a model file. The wrong kind anti-correlates cue and render, and every
    /// frame fails.
    #[arg(long, value_name = "KIND", value_enum)]
    pub depth_output: Option<DepthOutputArg>,
    /// Landmark network, ONNX: one input, a clip f32 [1, T, 3, H, W] of the last T frames (or
    /// [1, 3, H, W] with --landmark-clip-len 1), one output [1, N, 3] or [N, 3]: per branch a
    /// visibility in [0, 1] and u, v in [0, 1] of the frame. Needs --landmark-names.
    /// `bundled:landmarks-clip` names the test model built into bronchosim.
    #[arg(long, value_name = "FILE", requires = "landmark_names")]
    pub landmark_model: Option<PathBuf>,
    /// The landmark network's row names: a JSON array of branch names in output row order, as
    /// the airway names them (["Trachea", "RMB", "RB1", ...]). Needs --landmark-model.
    /// `bundled:landmarks-clip` names the built-in model's.
    #[arg(long, value_name = "FILE", requires = "landmark_model")]
    pub landmark_names: Option<PathBuf>,
    /// Frames per clip of the landmark network (T), 1 to 256.
    #[arg(long, value_name = "T", default_value_t = 16)]
    pub landmark_clip_len: usize,
    /// Input size of the landmark network per frame, WIDTHxHEIGHT pixels.
    #[arg(long, value_name = "WxH", default_value = "224x224", value_parser = parse_size)]
    pub landmark_input: (u32, u32),
    /// Times of the frames, seconds: one line per frame, the first number of each line is read,
    /// so a TUM file (a dataset's poses.tum) works; blank and # lines are skipped.
    #[arg(long, value_name = "FILE")]
    pub timestamps: Option<PathBuf>,
    /// Output folder for est.tum, frames.csv, summary.json and overlays/.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Do not render overlays/ (faster; est.tum, frames.csv and summary.json are still written).
    #[arg(long)]
    pub no_overlays: bool,
    /// Replace est.tum, frames.csv, summary.json and overlays/ in a non-empty output folder.
    #[arg(long)]
    pub force: bool,
}

/// `--depth-output`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum DepthOutputArg {
    /// Affine in inverse depth (near is large).
    Disparity,
    /// Affine in depth.
    Depth,
}

/// Parses `WIDTHxHEIGHT` (each 1 to 4096).
pub(crate) fn parse_size(text: &str) -> Result<(u32, u32), String> {
    let bad =
        || format!("expected WIDTHxHEIGHT in pixels, each 1 to 4096 (e.g. 378x378), got {text:?}");
    let (w, h) = text.split_once(['x', 'X']).ok_or_else(bad)?;
    let w: u32 = w.trim().parse().map_err(|_| bad())?;
    let h: u32 = h.trim().parse().map_err(|_| bad())?;
    if (1..=4096).contains(&w) && (1..=4096).contains(&h) {
        Ok((w, h))
    } else {
        Err(bad())
    }
}

/// Runs `bronchosim track`.
pub fn run(args: &TrackArgs) -> CliResult {
    let mut inputs = TrackInputs::new(
        &args.airway,
        &args.frames,
        &args.camera,
        &args.init,
        &args.out,
    );
    inputs.timestamps = args.timestamps.clone();
    inputs.overlays = !args.no_overlays;
    inputs.force = args.force;

    let spinner = ProgressBar::new_spinner();
    spinner.set_message("checking the frames and loading the airway");
    spinner.enable_steady_tick(std::time::Duration::from_millis(120));
    let opened = Recording::open(&inputs);
    spinner.finish_and_clear();
    let recording = match opened {
        Ok(r) => r,
        Err(e) if e.is_bad_input() => return Err(e).bad_input(),
        Err(e) => return Err(e).failed(),
    };
    let mut source = cue_source(args, &recording)?;

    let bar = ProgressBar::new(recording.frames().len() as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{msg:>10} [{bar:40}] {pos}/{len} frames  {per_sec}  ETA {eta}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_message("tracking");
    let result = recording.track(source.as_mut(), &mut |p: TrackProgress| {
        bar.set_position(p.done as u64);
    });
    bar.finish_and_clear();
    let summary = match result {
        Ok(s) => s,
        Err(e) if e.is_bad_input() => return Err(e).bad_input(),
        Err(e) => return Err(e).failed(),
    };
    println!(
        "{} frames, {} failed ({} cue errors), {} re-initialisations{}; tracking {:.1} ms/frame \
         median ({:.1} p95), cues {:.1} ms/frame, {:.1} ms/frame in all, {:.0} cost \
         evaluations/frame",
        summary.frames,
        summary.failed_frames,
        summary.cue_errors,
        summary.reinit_count,
        if summary.reinit_frames.is_empty() {
            String::new()
        } else {
            format!(
                " (frames {})",
                summary
                    .reinit_frames
                    .iter()
                    .map(usize::to_string)
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        },
        summary.track_ms_per_frame.median,
        summary.track_ms_per_frame.p95,
        summary.cue_ms_per_frame.median,
        summary.total_ms_per_frame.median,
        summary.evaluations_per_frame.median,
    );
    if let Some(first) = &summary.first_cue_error {
        eprintln!(
            "warning: {} of {} frames failed because the cue models gave no usable output \
             (first, {first}); each holds the previous frame's pose, and frames.csv's \
             `cue_error` column says why for every one",
            summary.cue_errors, summary.frames
        );
    }
    if 2 * summary.failed_frames > summary.frames && summary.cue_errors < summary.failed_frames {
        eprintln!(
            "warning: most frames failed (cost above tau). Check --init (the pose of the first \
             frame) and --depth-output (`depth` or `disparity`: the wrong one turns the depth \
             term against the truth)"
        );
    }
    println!("  -> {}", summary.out_dir.display());
    Ok(())
}

/// A model setting's error in terms of the flag that set it (the check is the scenario's, whose
/// messages name `[cues]` fields).
fn param_flag(e: CueParamError) -> anyhow::Error {
    let CueParamError::Invalid {
        field,
        value,
        allowed,
    } = e;
    let flag = match field.as_str() {
        "onnx_depth.model" => "--depth-model",
        "onnx_depth.input_width" | "onnx_depth.input_height" => "--depth-input",
        "onnx_landmarks.model" => "--landmark-model",
        "onnx_landmarks.names" => "--landmark-names",
        "onnx_landmarks.clip_len" => "--landmark-clip-len",
        "onnx_landmarks.input_width" | "onnx_landmarks.input_height" => "--landmark-input",
        _ => return anyhow::anyhow!("model setting `{field}` is {value}: allowed {allowed}"),
    };
    anyhow::anyhow!("invalid {flag} {value}: allowed {allowed}")
}

/// The cue source of the command line's models: the depth network, combined with the landmark
/// network when one is given. Warns about landmark rows whose branch the airway does not have
/// (the tracker ignores their detections).
fn cue_source(args: &TrackArgs, recording: &Recording) -> CliResult<Box<dyn CueSource>> {
    let mut depth = OnnxDepthParams::new(&args.depth_model);
    (depth.input_width, depth.input_height) = args.depth_input;
    depth.output = match args.depth_output {
        Some(DepthOutputArg::Disparity) => DepthOutput::Disparity,
        Some(DepthOutputArg::Depth) => DepthOutput::Depth,
        None => default_depth_output(&args.depth_model),
    };
    depth.validate().map_err(param_flag).bad_input()?;
    let landmarks = match (&args.landmark_model, &args.landmark_names) {
        (Some(model), Some(names)) => {
            let mut p = OnnxLandmarkParams::new(model, names);
            p.clip_len = args.landmark_clip_len;
            (p.input_width, p.input_height) = args.landmark_input;
            p.validate().map_err(param_flag).bad_input()?;
            Some(p)
        }
        _ => None,
    };
    onnx::load(&depth, landmarks.as_ref(), recording)
}

#[cfg(feature = "onnx")]
mod onnx {
    //! Loading the ONNX models (feature `onnx`).

    use std::path::Path;

    use anyhow::Context as _;
    use bronchosim_scenarios::cues::{BUNDLED_MODELS, BUNDLED_PREFIX, BundledModel};
    use bronchosim_tracker::cues::CombinedCues;
    use bronchosim_tracker::cues::onnx::{OnnxDepthCue, OnnxLandmarkCue};

    use super::{CueSource, OnnxDepthParams, OnnxLandmarkParams, Recording};
    use crate::exit::{Classify as _, CliResult};

    /// The bundled model `path` names (`bundled:NAME`), `None` for a file path.
    fn bundled(flag: &str, path: &Path) -> CliResult<Option<BundledModel>> {
        let Some(name) = path.to_str().and_then(|p| p.strip_prefix(BUNDLED_PREFIX)) else {
            return Ok(None);
        };
        let known = BUNDLED_MODELS
            .iter()
            .map(|m| format!("{BUNDLED_PREFIX}{}", m.name))
            .collect::<Vec<_>>()
            .join(", ");
        BUNDLED_MODELS
            .iter()
            .find(|m| m.name == name)
            .copied()
            .map(Some)
            .with_context(|| {
                format!(
                    "{flag} {}: no such bundled model (known: {known})",
                    path.display()
                )
            })
            .bad_input()
    }

    pub(super) fn load(
        depth: &OnnxDepthParams,
        landmarks: Option<&OnnxLandmarkParams>,
        recording: &Recording,
    ) -> CliResult<Box<dyn CueSource>> {
        let depth_cue = match bundled("--depth-model", &depth.model)? {
            Some(m) => OnnxDepthCue::from_bytes(m.onnx, depth),
            None => OnnxDepthCue::load(depth),
        }
        .context("--depth-model")
        .bad_input()?;
        let Some(p) = landmarks else {
            return Ok(Box::new(depth_cue));
        };
        let model = bundled("--landmark-model", &p.model)?;
        let names = bundled("--landmark-names", &p.names)?;
        let landmark_cue = match (model, names) {
            (None, None) => OnnxLandmarkCue::load(p),
            (model, names) => {
                let model_bytes = match model {
                    Some(m) => m.onnx.to_vec(),
                    None => std::fs::read(&p.model)
                        .with_context(|| {
                            format!("cannot read --landmark-model {}", p.model.display())
                        })
                        .bad_input()?,
                };
                let names_text = match names {
                    Some(m) => m
                        .names
                        .with_context(|| {
                            format!(
                                "--landmark-names {}: that bundled model has no names",
                                p.names.display()
                            )
                        })
                        .bad_input()?
                        .to_owned(),
                    None => std::fs::read_to_string(&p.names)
                        .with_context(|| {
                            format!("cannot read --landmark-names {}", p.names.display())
                        })
                        .bad_input()?,
                };
                OnnxLandmarkCue::from_bytes(&model_bytes, &names_text, p)
            }
        }
        .context("--landmark-model")
        .bad_input()?;
        let unknown: Vec<&str> = landmark_cue
            .names()
            .iter()
            .filter(|n| recording.map().branch_id(n).is_none())
            .map(String::as_str)
            .collect();
        if !unknown.is_empty() {
            eprintln!(
                "warning: the airway has no branch named {} (--landmark-names); their detections are ignored",
                unknown.join(", ")
            );
        }
        Ok(Box::new(CombinedCues::new(
            Box::new(depth_cue),
            Box::new(landmark_cue),
        )))
    }
}

#[cfg(not(feature = "onnx"))]
mod onnx {
    //! Without the `onnx` feature there is no model runtime.

    use super::{CueSource, OnnxDepthParams, OnnxLandmarkParams, Recording};
    use crate::exit::{Classify as _, CliResult};

    pub(super) fn load(
        _depth: &OnnxDepthParams,
        _landmarks: Option<&OnnxLandmarkParams>,
        _recording: &Recording,
    ) -> CliResult<Box<dyn CueSource>> {
        Err(anyhow::anyhow!(
            "this bronchosim was built without the `onnx` feature, so it cannot run \
             --depth-model; build it with `cargo build --release -p bronchosim-cli --features onnx`"
        ))
        .bad_input()
    }
}
