//! ONNX cue sources: a relative-depth network and a landmark network on the RGB frames, run by
//! [tract](https://github.com/sonos/tract) (pure Rust, CPU, single-threaded, so results do not
//! depend on the machine's thread count). Feature `onnx`.
//!
//! Each model is loaded once, its input fixed to the configured size, typed, optimised by
//! tract and made runnable; every frame then costs one resize, one normalisation and one run.
//!
//! # What a model must look like
//!
//! **Depth** ([`OnnxDepthCue`], settings [`OnnxDepthParams`]): exactly one input, f32, rank 4,
//! `[1, 3, H, W]` (`H`×`W` = `input_height`×`input_width`; a model that fixes other sizes in
//! its file is refused with the sizes it takes); exactly one output, f32, `[1, 1, h, w]`,
//! `[1, h, w]` or `[h, w]` with any `h`, `w` ≥ 1 (Depth-Anything exports give `[1, h, w]`).
//! The output is resized back to the frame (bilinear, pixel centres aligned) and reported as
//! [`DepthKind::Relative`] (`output = "depth"`) or [`DepthKind::Disparity`]
//! (`output = "disparity"`). Every value must be finite: a NaN or infinity fails the frame
//! with [`CueError::NonFinite`].
//!
//! **Landmarks** ([`OnnxLandmarkCue`], settings [`OnnxLandmarkParams`]): exactly one input,
//! f32, either a clip of rank 5, `[1, T, 3, H, W]` (`clip_layout = "ntchw"`) or
//! `[1, 3, T, H, W]` (`"ncthw"`) with `T = clip_len`, oldest frame first; or, when `clip_len`
//! is 1, a single frame `[1, 3, H, W]`. At the start of a video the oldest frame is repeated
//! to fill the clip. Exactly one output, f32, `[1, N, 3]` or `[N, 3]`, `N` the number of
//! names in the sidecar JSON (an array of branch names in row order); row `i` is
//! `(visibility, u, v)` of branch `names[i]`, visibility in [0, 1] (apply the sigmoid in the
//! graph), `u`, `v` normalised to [0, 1] of the frame's width and height (0 is the left or
//! top edge of the image, 1 the right or bottom edge), so frame pixel `u·W − 0.5`. Rows below
//! `min_score` are not reported; a non-finite value fails the frame with
//! [`CueError::NonFinite`], a visibility outside [0, 1] with [`CueError::Model`].
//!
//! **Frames**: 8-bit sRGB ([`RgbFrame`]), any size, the same size for the whole video (the
//! first frame fixes it); each is resized to the input size, divided by 255 and normalised
//! per channel, `(x − mean[c]) / std[c]`, in the configured channel order.
//!
//! Load-time problems (a missing file, not an ONNX file, a wrong input rank, type or size, a
//! wrong output shape or type, a bad sidecar) are an [`OnnxError`] that names the file and
//! what is allowed; run-time problems (a frame of the wrong size, NaN outputs) are a
//! [`CueError`] for that frame only, so tracking goes on. A model whose output is non-finite on
//! *every* frame of a job is broken, and the jobs (`bronchosim run`, `bronchosim track`) refuse
//! it; that rule lives with them, since only they know when the video ends.
//!
//! ```no_run
//! use bronchosim_tracker::cues::onnx::{OnnxDepthCue, OnnxDepthParams};
//! let mut params = OnnxDepthParams::new("tools/onnx_fixtures/depth_inverse_square.onnx");
//! params.output = bronchosim_tracker::cues::DepthOutput::Depth;
//! let cue = OnnxDepthCue::load(&params)?;
//! # Ok::<(), bronchosim_tracker::cues::onnx::OnnxError>(())
//! ```

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use tract_onnx::prelude::{
    DatumType, Framework, InferenceFact, InferenceModelExt, IntoTValue, Tensor, TypedSimplePlan,
    tvec,
};

pub use super::onnx_params::{
    ChannelOrder, ClipLayout, IMAGENET_MEAN, IMAGENET_STD, MAX_CLIP_LEN, MAX_INPUT_SIDE,
    OnnxDepthParams, OnnxInput, OnnxLandmarkParams,
};
use super::params::{CueParamError, DepthOutput};
use super::{
    CueError, CueInput, CueSource, Cues, DepthCue, DepthKind, LandmarkDetection, RgbFrame,
};

/// Name of [`OnnxDepthCue`] in messages and metrics.
pub const DEPTH_SOURCE_NAME: &str = "onnx-depth";
/// Name of [`OnnxLandmarkCue`] in messages and metrics.
pub const LANDMARK_SOURCE_NAME: &str = "onnx-landmarks";

/// Why an ONNX model (or its sidecar) could not be loaded. Every message ends with the file.
#[derive(Debug, thiserror::Error)]
pub enum OnnxError {
    /// The settings are out of range.
    #[error("{0}")]
    Params(#[from] CueParamError),
    /// The file could not be read, or is not an ONNX model tract can parse.
    #[error("cannot read the ONNX model ({reason}): {path}")]
    Read {
        /// What went wrong.
        reason: String,
        /// The model file.
        path: PathBuf,
    },
    /// The model's inputs do not fit (count, rank, element type or fixed sizes).
    #[error("the model's input does not fit: {reason}: {path}")]
    Input {
        /// What was found and what is allowed.
        reason: String,
        /// The model file.
        path: PathBuf,
    },
    /// The model's outputs do not fit (count, element type or shape).
    #[error("the model's output does not fit: {reason}: {path}")]
    Output {
        /// What was found and what is allowed.
        reason: String,
        /// The model file.
        path: PathBuf,
    },
    /// tract could not type, optimise or plan the model (an unsupported operator, say).
    #[error("tract cannot prepare the model ({reason}): {path}")]
    Prepare {
        /// tract's message.
        reason: String,
        /// The model file.
        path: PathBuf,
    },
    /// The landmark names sidecar could not be read or does not fit the model.
    #[error("landmark names: {reason}: {path}")]
    Names {
        /// What was found and what is allowed.
        reason: String,
        /// The sidecar file.
        path: PathBuf,
    },
}

/// A loaded, optimised, runnable model with one f32 input of a fixed shape.
#[derive(Debug)]
struct Model {
    plan: Arc<TypedSimplePlan>,
    input_shape: Vec<usize>,
    path: PathBuf,
}

/// Where a model's bytes come from.
enum ModelBytes<'a> {
    File(&'a Path),
    Memory(&'a [u8], &'a Path),
}

impl ModelBytes<'_> {
    fn path(&self) -> &Path {
        match self {
            ModelBytes::File(p) | ModelBytes::Memory(_, p) => p,
        }
    }
}

fn fmt_shape(dims: &[String]) -> String {
    format!("[{}]", dims.join(", "))
}

impl Model {
    /// Parses the model, checks its one input against `allowed` shapes (the first whose rank
    /// matches is used), fixes the input to that shape, optimises and plans it; checks that it
    /// has one f32 output whose rank is in `output_ranks` (when known).
    fn load(
        bytes: ModelBytes<'_>,
        shapes: &[Vec<usize>],
        allowed: &str,
        output_ranks: &[usize],
        output_allowed: &str,
    ) -> Result<Model, OnnxError> {
        let path = bytes.path().to_path_buf();
        let onnx = tract_onnx::onnx();
        let parsed = match bytes {
            ModelBytes::File(p) => {
                if !p.is_file() {
                    return Err(OnnxError::Read {
                        reason: if p.exists() {
                            "not a file".to_owned()
                        } else {
                            "no such file".to_owned()
                        },
                        path,
                    });
                }
                onnx.model_for_path(p)
            }
            ModelBytes::Memory(b, _) => onnx.model_for_read(&mut std::io::Cursor::new(b)),
        };
        let model = parsed.map_err(|e| OnnxError::Read {
            reason: format!("{e:#}"),
            path: path.clone(),
        })?;
        let input_err = |reason: String| OnnxError::Input {
            reason,
            path: path.clone(),
        };
        if model.inputs.len() != 1 {
            return Err(input_err(format!(
                "it has {} inputs; allowed: exactly one, {allowed}",
                model.inputs.len()
            )));
        }
        if model.outputs.len() != 1 {
            return Err(OnnxError::Output {
                reason: format!(
                    "it has {} outputs; allowed: exactly one, {output_allowed}",
                    model.outputs.len()
                ),
                path,
            });
        }
        let fact = model
            .input_fact(0)
            .map_err(|e| input_err(format!("{e:#}")))?;
        // What the file declares; unknown ("?") and symbolic ("height") parts are left open.
        // (tract prints a partial fact as `?` where it knows nothing.)
        let dt = format!("{:?}", fact.datum_type);
        let f32_name = format!("{:?}", DatumType::F32);
        if dt != "?" && dt != f32_name {
            return Err(input_err(format!(
                "its element type is {dt}; allowed: f32, {allowed}"
            )));
        }
        let declared: Option<Vec<Option<i64>>> = if fact.shape.is_open() {
            None
        } else {
            Some(
                fact.shape
                    .dims()
                    .map(|d| d.to_string().parse::<i64>().ok())
                    .collect(),
            )
        };
        let shape = match &declared {
            None => shapes[0].clone(),
            Some(dims) => {
                let shown = fmt_shape(
                    &dims
                        .iter()
                        .map(|d| d.map_or_else(|| "?".to_owned(), |v| v.to_string()))
                        .collect::<Vec<_>>(),
                );
                let Some(want) = shapes.iter().find(|s| s.len() == dims.len()) else {
                    return Err(input_err(format!(
                        "it takes a rank-{} tensor {shown}; allowed: {allowed}",
                        dims.len()
                    )));
                };
                for (i, (d, w)) in dims.iter().zip(want).enumerate() {
                    if let Some(d) = d
                        && *d != *w as i64
                    {
                        return Err(input_err(format!(
                            "it takes {shown} and the settings ask for {} (axis {i} differs); \
                             allowed: {allowed}",
                            fmt_shape(&want.iter().map(ToString::to_string).collect::<Vec<_>>())
                        )));
                    }
                }
                want.clone()
            }
        };
        let prepare_err = |e: tract_onnx::prelude::TractError| OnnxError::Prepare {
            reason: format!("{e:#}"),
            path: path.clone(),
        };
        let typed = model
            .with_input_fact(0, InferenceFact::dt_shape(DatumType::F32, shape.clone()))
            .map_err(prepare_err)?
            .into_optimized()
            .map_err(prepare_err)?;
        let out = typed.output_fact(0).map_err(prepare_err)?;
        let output_err = |reason: String| OnnxError::Output {
            reason,
            path: path.clone(),
        };
        if out.datum_type != DatumType::F32 {
            return Err(output_err(format!(
                "its element type is {:?}; allowed: f32, {output_allowed}",
                out.datum_type
            )));
        }
        let rank = out.shape.rank();
        if !output_ranks.contains(&rank) {
            return Err(output_err(format!(
                "it gives a rank-{rank} tensor {:?}; allowed: {output_allowed}",
                out.shape
            )));
        }
        let plan = TypedSimplePlan::new(typed).map_err(prepare_err)?;
        Ok(Model {
            plan,
            input_shape: shape,
            path,
        })
    }

    /// Runs the model on `input` (laid out as `self.input_shape`), giving the output's shape
    /// and values (row-major).
    fn run(&self, input: &[f32], source_name: &str) -> Result<(Vec<usize>, Vec<f32>), CueError> {
        let model_err = |reason: String| CueError::Model {
            source_name: source_name.to_owned(),
            reason,
        };
        let tensor = Tensor::from_shape(&self.input_shape, input)
            .map_err(|e| model_err(format!("input tensor: {e:#}")))?;
        let outputs = self
            .plan
            .run(tvec!(tensor.into_tvalue()))
            .map_err(|e| model_err(format!("running {} failed: {e:#}", self.path.display())))?;
        let Some(out) = outputs.first() else {
            return Err(model_err(format!("{} gave no output", self.path.display())));
        };
        let view = out
            .to_plain_array_view::<f32>()
            .map_err(|e| model_err(format!("output of {}: {e:#}", self.path.display())))?;
        Ok((view.shape().to_vec(), view.iter().copied().collect()))
    }
}

/// Checks a frame's buffer and that it has the video's size (the first frame fixes it).
fn check_frame(
    frame: &RgbFrame<'_>,
    video_size: &mut Option<(u32, u32)>,
    source_name: &str,
) -> Result<(), CueError> {
    let bad = |reason: String| CueError::BadInput {
        source_name: source_name.to_owned(),
        reason,
    };
    if frame.width == 0 || frame.height == 0 {
        return Err(bad(format!(
            "the frame is {}×{}; allowed: at least 1×1",
            frame.width, frame.height
        )));
    }
    let want = frame.width as usize * frame.height as usize * 3;
    if frame.pixels.len() != want {
        return Err(bad(format!(
            "a {}×{} RGB frame has {want} bytes, this one {}",
            frame.width,
            frame.height,
            frame.pixels.len()
        )));
    }
    match *video_size {
        None => *video_size = Some((frame.width, frame.height)),
        Some((w, h)) if (w, h) != (frame.width, frame.height) => {
            return Err(bad(format!(
                "the frame is {}×{}, the video's frames are {w}×{h}; allowed: one size for \
                 the whole video",
                frame.width, frame.height
            )));
        }
        Some(_) => {}
    }
    Ok(())
}

/// Bilinear sample positions of an axis resized from `from` to `to` samples, pixel centres
/// aligned: output sample `i` reads input position `(i + 0.5)·from/to − 0.5`, clamped to the
/// edge samples. Gives `(lower index, upper index, weight of the upper)` per output sample.
fn axis_taps(from: u32, to: u32) -> Vec<(usize, usize, f32)> {
    let last = from.saturating_sub(1) as usize;
    (0..to)
        .map(|i| {
            let x = ((f64::from(i) + 0.5) * f64::from(from) / f64::from(to) - 0.5)
                .clamp(0.0, last as f64);
            let lo = x.floor() as usize;
            let hi = (lo + 1).min(last);
            (lo, hi, (x - lo as f64) as f32)
        })
        .collect()
}

/// Writes `frame`, resized to the input size and normalised, as three planes into `out`
/// (`out[c·plane_stride + y·width + x]`, `c` in the model's channel order).
fn preprocess(frame: &RgbFrame<'_>, input: &OnnxInput, out: &mut [f32], plane_stride: usize) {
    let xs = axis_taps(frame.width, input.width);
    let ys = axis_taps(frame.height, input.height);
    let w = input.width as usize;
    let src_w = frame.width as usize;
    // Channel c of the model reads colour `src[c]` of the frame.
    let src = match input.channels {
        ChannelOrder::Rgb => [0, 1, 2],
        ChannelOrder::Bgr => [2, 1, 0],
    };
    let scale: [f32; 3] = std::array::from_fn(|c| 1.0 / (255.0 * input.std[c]));
    let offset: [f32; 3] = std::array::from_fn(|c| input.mean[c] / input.std[c]);
    let px = |x: usize, y: usize, k: usize| f32::from(frame.pixels[(y * src_w + x) * 3 + k]);
    for (j, &(y0, y1, fy)) in ys.iter().enumerate() {
        for (i, &(x0, x1, fx)) in xs.iter().enumerate() {
            for (c, &k) in src.iter().enumerate() {
                let top = px(x0, y0, k) * (1.0 - fx) + px(x1, y0, k) * fx;
                let bottom = px(x0, y1, k) * (1.0 - fx) + px(x1, y1, k) * fx;
                let v = top * (1.0 - fy) + bottom * fy;
                out[c * plane_stride + j * w + i] = v * scale[c] - offset[c];
            }
        }
    }
}

/// Resizes a row-major `w`×`h` map to `to_w`×`to_h` (bilinear, pixel centres aligned).
fn resize_map(values: &[f32], w: u32, h: u32, to_w: u32, to_h: u32) -> Vec<f32> {
    if (w, h) == (to_w, to_h) {
        return values.to_vec();
    }
    let xs = axis_taps(w, to_w);
    let ys = axis_taps(h, to_h);
    let w = w as usize;
    let mut out = Vec::with_capacity(to_w as usize * to_h as usize);
    for &(y0, y1, fy) in &ys {
        for &(x0, x1, fx) in &xs {
            let top = values[y0 * w + x0] * (1.0 - fx) + values[y0 * w + x1] * fx;
            let bottom = values[y1 * w + x0] * (1.0 - fx) + values[y1 * w + x1] * fx;
            out.push(top * (1.0 - fy) + bottom * fy);
        }
    }
    out
}

/// Counts the non-finite values, and the first one's index.
fn non_finite(values: &[f32]) -> Option<(usize, usize)> {
    let first = values.iter().position(|v| !v.is_finite())?;
    Some((values.iter().filter(|v| !v.is_finite()).count(), first))
}

/// A relative depth map per frame from an ONNX depth network (see the module docs for the
/// shapes it accepts).
#[derive(Debug)]
pub struct OnnxDepthCue {
    model: Model,
    input: OnnxInput,
    kind: DepthKind,
    video_size: Option<(u32, u32)>,
    buffer: Vec<f32>,
}

const DEPTH_INPUT_ALLOWED: &str = "f32 [1, 3, input_height, input_width]";
const DEPTH_OUTPUT_ALLOWED: &str = "f32 [1, 1, h, w], [1, h, w] or [h, w]";

impl OnnxDepthCue {
    /// Loads, checks and optimises the model file `params.model`.
    pub fn load(params: &OnnxDepthParams) -> Result<Self, OnnxError> {
        params.validate()?;
        Self::build(params, ModelBytes::File(&params.model))
    }

    /// As [`OnnxDepthCue::load`], from the bytes of an ONNX file (a model compiled into a
    /// program); `params.model` only names it in messages.
    pub fn from_bytes(bytes: &[u8], params: &OnnxDepthParams) -> Result<Self, OnnxError> {
        params.validate()?;
        Self::build(params, ModelBytes::Memory(bytes, &params.model))
    }

    fn build(params: &OnnxDepthParams, bytes: ModelBytes<'_>) -> Result<Self, OnnxError> {
        let input = params.input();
        let shape = vec![1, 3, input.height as usize, input.width as usize];
        let model = Model::load(
            bytes,
            &[shape],
            DEPTH_INPUT_ALLOWED,
            &[2, 3, 4],
            DEPTH_OUTPUT_ALLOWED,
        )?;
        // The batch and channel axes must be 1 where the file fixes them.
        if let Ok(out) = model.plan.model().output_fact(0) {
            let dims: Vec<Option<i64>> = out.shape.iter().map(|d| d.to_i64().ok()).collect();
            let leading = dims.len().saturating_sub(2);
            if dims[..leading].iter().any(|d| d.is_some_and(|d| d != 1)) {
                return Err(OnnxError::Output {
                    reason: format!("it gives {:?}; allowed: {DEPTH_OUTPUT_ALLOWED}", out.shape),
                    path: model.path.clone(),
                });
            }
        }
        let kind = match params.output {
            DepthOutput::Depth => DepthKind::Relative,
            DepthOutput::Disparity => DepthKind::Disparity,
        };
        Ok(Self {
            buffer: vec![0.0; 3 * input.width as usize * input.height as usize],
            model,
            input,
            kind,
            video_size: None,
        })
    }

    /// The model's depth map for one frame, at the model's output size: `(width, height,
    /// values)`. What [`CueSource::cues`] resizes back to the frame.
    pub fn raw_output(&mut self, frame: &RgbFrame<'_>) -> Result<(u32, u32, Vec<f32>), CueError> {
        check_frame(frame, &mut self.video_size, DEPTH_SOURCE_NAME)?;
        let plane = self.input.width as usize * self.input.height as usize;
        preprocess(frame, &self.input, &mut self.buffer, plane);
        let (shape, values) = self.model.run(&self.buffer, DEPTH_SOURCE_NAME)?;
        let model_err = |reason: String| CueError::Model {
            source_name: DEPTH_SOURCE_NAME.to_owned(),
            reason: format!("{reason}: {}", self.model.path.display()),
        };
        let non_finite_err = |reason: String| CueError::NonFinite {
            source_name: DEPTH_SOURCE_NAME.to_owned(),
            reason: format!("{reason}: {}", self.model.path.display()),
        };
        let (h, w) = match shape.as_slice() {
            [1, 1, h, w] | [1, h, w] | [h, w] => (*h, *w),
            other => {
                return Err(model_err(format!(
                    "the output is {other:?}; allowed: {DEPTH_OUTPUT_ALLOWED}"
                )));
            }
        };
        if h == 0 || w == 0 || h > MAX_INPUT_SIDE as usize || w > MAX_INPUT_SIDE as usize {
            return Err(model_err(format!(
                "the output map is {w}×{h}; allowed: 1..={MAX_INPUT_SIDE} on each side"
            )));
        }
        if let Some((count, first)) = non_finite(&values) {
            return Err(non_finite_err(format!(
                "{count} of {} output values are not finite (the first at row {}, column {}, \
                 is {}); allowed: finite values only",
                values.len(),
                first / w,
                first % w,
                values[first]
            )));
        }
        Ok((w as u32, h as u32, values))
    }
}

impl CueSource for OnnxDepthCue {
    fn name(&self) -> &str {
        DEPTH_SOURCE_NAME
    }

    fn cues(&mut self, input: &CueInput<'_>) -> Result<Cues, CueError> {
        let Some(frame) = input.frame() else {
            return Err(CueError::BadInput {
                source_name: DEPTH_SOURCE_NAME.to_owned(),
                reason: "the clip holds no frame".to_owned(),
            });
        };
        let (w, h, values) = self.raw_output(frame)?;
        let values = resize_map(&values, w, h, frame.width, frame.height);
        Ok(Cues {
            depth: Some(DepthCue {
                width: frame.width,
                height: frame.height,
                values,
                kind: self.kind,
            }),
            landmarks: Vec::new(),
        })
    }
}

/// Landmark detections per frame from an ONNX landmark network on a clip of recent frames
/// (see the module docs for the shapes it accepts).
#[derive(Debug)]
pub struct OnnxLandmarkCue {
    model: Model,
    input: OnnxInput,
    names: Vec<String>,
    clip_len: usize,
    layout: ClipLayout,
    min_score: f32,
    video_size: Option<(u32, u32)>,
    /// Preprocessed frames by frame index, oldest first (at most `clip_len`).
    cache: VecDeque<(usize, Vec<f32>)>,
    buffer: Vec<f32>,
}

const LANDMARK_INPUT_ALLOWED: &str = "f32 [1, clip_len, 3, input_height, input_width] \
     (clip_layout = \"ntchw\"), [1, 3, clip_len, input_height, input_width] (\"ncthw\"), or \
     [1, 3, input_height, input_width] when clip_len = 1";
const LANDMARK_OUTPUT_ALLOWED: &str = "f32 [1, N, 3] or [N, 3], N = the number of names";

/// Reads a names sidecar: a JSON array of unique, non-empty branch names.
fn parse_names(text: &str, path: &Path) -> Result<Vec<String>, OnnxError> {
    let err = |reason: String| OnnxError::Names {
        reason,
        path: path.to_path_buf(),
    };
    let names: Vec<String> = serde_json::from_str(text).map_err(|e| {
        err(format!(
            "{e}; allowed: a JSON array of branch names in output row order, \
             [\"Trachea\", \"RMB\", …]"
        ))
    })?;
    if names.is_empty() {
        return Err(err(
            "the array is empty; allowed: at least one name".to_owned()
        ));
    }
    for (i, n) in names.iter().enumerate() {
        if n.trim().is_empty() {
            return Err(err(format!("name {i} is empty; allowed: a branch name")));
        }
        if names[..i].contains(n) {
            return Err(err(format!(
                "`{n}` appears twice (rows {} and {i}); allowed: one row per branch",
                names[..i].iter().position(|m| m == n).unwrap_or(0)
            )));
        }
    }
    Ok(names)
}

impl OnnxLandmarkCue {
    /// Loads, checks and optimises the model file `params.model` and reads its names sidecar
    /// `params.names`.
    pub fn load(params: &OnnxLandmarkParams) -> Result<Self, OnnxError> {
        params.validate()?;
        let text = std::fs::read_to_string(&params.names).map_err(|e| OnnxError::Names {
            reason: format!("cannot read it ({e})"),
            path: params.names.clone(),
        })?;
        let names = parse_names(&text, &params.names)?;
        Self::build(params, names, ModelBytes::File(&params.model))
    }

    /// As [`OnnxLandmarkCue::load`], from the bytes of an ONNX file and the text of its names
    /// sidecar; `params.model` and `params.names` only name them in messages.
    pub fn from_bytes(
        model: &[u8],
        names_json: &str,
        params: &OnnxLandmarkParams,
    ) -> Result<Self, OnnxError> {
        params.validate()?;
        let names = parse_names(names_json, &params.names)?;
        Self::build(params, names, ModelBytes::Memory(model, &params.model))
    }

    fn build(
        params: &OnnxLandmarkParams,
        names: Vec<String>,
        bytes: ModelBytes<'_>,
    ) -> Result<Self, OnnxError> {
        let input = params.input();
        let (h, w, t) = (input.height as usize, input.width as usize, params.clip_len);
        let mut shapes = vec![match params.clip_layout {
            ClipLayout::Ntchw => vec![1, t, 3, h, w],
            ClipLayout::Ncthw => vec![1, 3, t, h, w],
        }];
        if t == 1 {
            shapes.push(vec![1, 3, h, w]);
        }
        let model = Model::load(
            bytes,
            &shapes,
            LANDMARK_INPUT_ALLOWED,
            &[2, 3],
            LANDMARK_OUTPUT_ALLOWED,
        )?;
        if let Ok(out) = model.plan.model().output_fact(0)
            && let Some(dims) = out.shape.as_concrete()
        {
            let ok = matches!(dims, [1, n, 3] | [n, 3] if *n == names.len());
            if !ok {
                return Err(OnnxError::Output {
                    reason: format!(
                        "it gives {dims:?} for {} names; allowed: {LANDMARK_OUTPUT_ALLOWED}",
                        names.len()
                    ),
                    path: model.path.clone(),
                });
            }
        }
        Ok(Self {
            buffer: vec![0.0; t * 3 * h * w],
            model,
            input,
            names,
            clip_len: t,
            layout: params.clip_layout,
            min_score: params.min_score,
            video_size: None,
            cache: VecDeque::new(),
        })
    }

    /// The branch names of the output rows, in order.
    pub fn names(&self) -> &[String] {
        &self.names
    }
}

impl CueSource for OnnxLandmarkCue {
    fn name(&self) -> &str {
        LANDMARK_SOURCE_NAME
    }

    fn clip_len(&self) -> usize {
        self.clip_len
    }

    fn cues(&mut self, input: &CueInput<'_>) -> Result<Cues, CueError> {
        let bad = |reason: String| CueError::BadInput {
            source_name: LANDMARK_SOURCE_NAME.to_owned(),
            reason,
        };
        let Some(frame) = input.frame() else {
            return Err(bad("the clip holds no frame".to_owned()));
        };
        let (fw, fh) = (frame.width, frame.height);
        // The last clip_len frames, oldest first; frame numbers count back from this one.
        let clip = &input.clip[input.clip.len().saturating_sub(self.clip_len)..];
        for f in clip {
            check_frame(f, &mut self.video_size, LANDMARK_SOURCE_NAME)?;
        }
        // A new video (frame numbers went back) invalidates the cache.
        if self
            .cache
            .back()
            .is_some_and(|(last, _)| *last >= input.index)
        {
            self.cache.clear();
        }
        let first_index = input.index + 1 - clip.len().min(input.index + 1);
        let plane = self.input.width as usize * self.input.height as usize;
        // Frames seen before are taken from the cache, not resized again.
        let mut old = std::mem::take(&mut self.cache);
        for (k, f) in clip.iter().enumerate() {
            let index = first_index + k;
            let planes = match old.iter_mut().find(|(i, _)| *i == index) {
                Some((_, p)) => std::mem::take(p),
                None => {
                    let mut p = vec![0.0; 3 * plane];
                    preprocess(f, &self.input, &mut p, plane);
                    p
                }
            };
            self.cache.push_back((index, planes));
        }
        let planes = &self.cache;
        let t = self.clip_len;
        let missing = t - planes.len();
        for slot in 0..t {
            // Slots before the first real frame repeat the oldest one.
            let p = &planes[slot.saturating_sub(missing)].1;
            for c in 0..3 {
                let dst = match (self.model.input_shape.len(), self.layout) {
                    (5, ClipLayout::Ncthw) => (c * t + slot) * plane,
                    _ => (slot * 3 + c) * plane,
                };
                self.buffer[dst..dst + plane].copy_from_slice(&p[c * plane..(c + 1) * plane]);
            }
        }
        let (shape, values) = self.model.run(&self.buffer, LANDMARK_SOURCE_NAME)?;
        let model_err = |reason: String| CueError::Model {
            source_name: LANDMARK_SOURCE_NAME.to_owned(),
            reason: format!("{reason}: {}", self.model.path.display()),
        };
        let non_finite_err = |reason: String| CueError::NonFinite {
            source_name: LANDMARK_SOURCE_NAME.to_owned(),
            reason: format!("{reason}: {}", self.model.path.display()),
        };
        let n = self.names.len();
        match shape.as_slice() {
            [1, rows, 3] | [rows, 3] if *rows == n => {}
            other => {
                return Err(model_err(format!(
                    "the output is {other:?} for {n} names; allowed: {LANDMARK_OUTPUT_ALLOWED}"
                )));
            }
        }
        if let Some((count, first)) = non_finite(&values) {
            return Err(non_finite_err(format!(
                "{count} of {} output values are not finite (the first in row {}, `{}`); \
                 allowed: finite values only",
                values.len(),
                first / 3,
                self.names[first / 3]
            )));
        }
        let mut landmarks = Vec::new();
        for (i, row) in values.chunks_exact(3).enumerate() {
            let (score, u, v) = (row[0], row[1], row[2]);
            if !(0.0..=1.0).contains(&score) {
                return Err(model_err(format!(
                    "row {i} (`{}`) has visibility {score}; allowed: 0..=1 (apply the sigmoid \
                     in the graph)",
                    self.names[i]
                )));
            }
            if score < self.min_score {
                continue;
            }
            landmarks.push(LandmarkDetection {
                branch: self.names[i].clone(),
                score,
                u: u * fw as f32 - 0.5,
                v: v * fh as f32 - 0.5,
            });
        }
        Ok(Cues {
            depth: None,
            landmarks,
        })
    }
}

#[cfg(test)]
#[path = "onnx_tests.rs"]
mod tests;
