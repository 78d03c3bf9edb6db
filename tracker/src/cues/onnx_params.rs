//! Settings of the ONNX cue sources: which model file, how a frame becomes its input tensor and
//! how its output is read. Plain data, always compiled (a scenario file can name them in a
//! build without the `onnx` feature and get a clear error when it runs); the sources
//! themselves are in [`super::onnx`] (feature `onnx`).

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::params::{CueParamError, DepthOutput};

/// ImageNet channel means (RGB order), what Depth-Anything-style and most video models use.
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet channel standard deviations (RGB order).
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Largest input side a model may ask for, pixels: far above any depth or video network.
pub const MAX_INPUT_SIDE: u32 = 4096;

/// Longest clip a landmark model may take, frames.
pub const MAX_CLIP_LEN: usize = 256;

/// The order of the three colour planes of a model's input.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ChannelOrder {
    /// Red, green, blue (PyTorch models).
    #[default]
    Rgb,
    /// Blue, green, red (models trained on OpenCV-loaded images).
    Bgr,
}

/// How the frames of a clip are laid out in a landmark model's rank-5 input.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClipLayout {
    /// `[1, T, 3, H, W]`: frames first, then colour planes.
    #[default]
    Ntchw,
    /// `[1, 3, T, H, W]`: colour planes first (VideoMAE / 3-D convolution models).
    Ncthw,
}

/// A model's input tensor as the sources build it: a frame is resized to `width`×`height`
/// (bilinear, pixel centres aligned), its 8-bit sRGB values divided by 255, then
/// `(x − mean[c]) / std[c]` per channel `c` (in the model's channel order), laid out as
/// planes (NCHW).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OnnxInput {
    /// Columns of the model input.
    pub width: u32,
    /// Rows of the model input.
    pub height: u32,
    /// Per-channel mean, in the order of `channels`.
    pub mean: [f32; 3],
    /// Per-channel standard deviation, in the order of `channels`.
    pub std: [f32; 3],
    /// Plane order.
    pub channels: ChannelOrder,
}

/// Checks the input fields of an ONNX section (named `{prefix}.input_width`, `{prefix}.mean` …).
fn validate_input(prefix: &str, input: &OnnxInput) -> Result<(), CueParamError> {
    for (name, v) in [("input_width", input.width), ("input_height", input.height)] {
        if !(1..=MAX_INPUT_SIDE).contains(&v) {
            return Err(invalid(
                &format!("{prefix}.{name}"),
                v,
                &format!("1..={MAX_INPUT_SIDE}"),
            ));
        }
    }
    if !input.mean.iter().all(|m| m.is_finite() && m.abs() <= 10.0) {
        return Err(invalid(
            &format!("{prefix}.mean"),
            format!("{:?}", input.mean),
            "three numbers in -10..=10",
        ));
    }
    if !input
        .std
        .iter()
        .all(|s| s.is_finite() && (1e-6..=100.0).contains(s))
    {
        return Err(invalid(
            &format!("{prefix}.std"),
            format!("{:?}", input.std),
            "three numbers in 1e-6..=100",
        ));
    }
    Ok(())
}

/// An ONNX relative-depth network (Depth-Anything / EndoOmni style): one input `[1, 3, H, W]`
/// f32, one output `[1, 1, h, w]`, `[1, h, w]` or `[h, w]` f32 at any resolution (resized back
/// to the frame). The `[cues.onnx_depth]` table of a scenario.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OnnxDepthParams {
    /// The `.onnx` file. In a scenario, relative to the scenario file's folder (or
    /// `bundled:NAME`, see `scenarios/README.md`).
    pub model: PathBuf,
    /// Columns of the model input. 1..=4096; default 378.
    #[serde(default = "side_378")]
    pub input_width: u32,
    /// Rows of the model input. 1..=4096; default 378.
    #[serde(default = "side_378")]
    pub input_height: u32,
    /// Per-channel mean subtracted after scaling to [0, 1], in the order of `channels`. Each
    /// −10..=10; default ImageNet's.
    #[serde(default = "imagenet_mean")]
    pub mean: [f32; 3],
    /// Per-channel standard deviation divided by, in the order of `channels`. Each
    /// 1e-6..=100; default ImageNet's.
    #[serde(default = "imagenet_std")]
    pub std: [f32; 3],
    /// `"rgb"` (default) or `"bgr"`.
    #[serde(default)]
    pub channels: ChannelOrder,
    /// What the output is: `"depth"` (affine in depth) or `"disparity"` (affine in inverse
    /// depth, what Depth-Anything-style models give). Default `"disparity"`.
    #[serde(default = "disparity")]
    pub output: DepthOutput,
}

fn side_378() -> u32 {
    378
}

fn side_224() -> u32 {
    224
}

fn imagenet_mean() -> [f32; 3] {
    IMAGENET_MEAN
}

fn imagenet_std() -> [f32; 3] {
    IMAGENET_STD
}

fn disparity() -> DepthOutput {
    DepthOutput::Disparity
}

impl OnnxDepthParams {
    /// Default settings for the model at `model`: 378×378 ImageNet-normalised RGB input,
    /// disparity output.
    pub fn new(model: impl Into<PathBuf>) -> Self {
        Self {
            model: model.into(),
            input_width: side_378(),
            input_height: side_378(),
            mean: IMAGENET_MEAN,
            std: IMAGENET_STD,
            channels: ChannelOrder::Rgb,
            output: DepthOutput::Disparity,
        }
    }

    /// The input tensor these settings describe.
    pub fn input(&self) -> OnnxInput {
        OnnxInput {
            width: self.input_width,
            height: self.input_height,
            mean: self.mean,
            std: self.std,
            channels: self.channels,
        }
    }

    /// Checks every field (named `onnx_depth.*`).
    pub fn validate(&self) -> Result<(), CueParamError> {
        check_path("onnx_depth.model", &self.model)?;
        validate_input("onnx_depth", &self.input())
    }
}

/// An ONNX landmark network (EndoMamba style): one input, a clip `[1, T, 3, H, W]` (or
/// `[1, 3, T, H, W]`, see [`ClipLayout`]) of the last `T = clip_len` frames, or a single frame
/// `[1, 3, H, W]` when `clip_len` is 1; one output `[1, N, 3]` or `[N, 3]` whose row `i` is
/// (visibility in [0, 1], u, v) of the branch named by entry `i` of the sidecar, u and v
/// normalised to [0, 1] of the frame's width and height (0 = the left or top edge). The
/// `[cues.onnx_landmarks]` table of a scenario.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OnnxLandmarkParams {
    /// The `.onnx` file (resolved like [`OnnxDepthParams::model`]).
    pub model: PathBuf,
    /// The sidecar JSON: an array of the N branch names, `["Trachea", "RMB", …]`, in output
    /// row order (resolved like `model`).
    pub names: PathBuf,
    /// Frames per clip, oldest first, the current frame last; at the start of a video the
    /// oldest frame is repeated to fill the clip. 1..=256; default 16.
    #[serde(default = "sixteen")]
    pub clip_len: usize,
    /// Layout of a rank-5 clip input: `"ntchw"` (default) or `"ncthw"`.
    #[serde(default)]
    pub clip_layout: ClipLayout,
    /// Columns of the model input per frame. 1..=4096; default 224.
    #[serde(default = "side_224")]
    pub input_width: u32,
    /// Rows of the model input per frame. 1..=4096; default 224.
    #[serde(default = "side_224")]
    pub input_height: u32,
    /// Per-channel mean (as [`OnnxDepthParams::mean`]); default ImageNet's.
    #[serde(default = "imagenet_mean")]
    pub mean: [f32; 3],
    /// Per-channel standard deviation (as [`OnnxDepthParams::std`]); default ImageNet's.
    #[serde(default = "imagenet_std")]
    pub std: [f32; 3],
    /// `"rgb"` (default) or `"bgr"`.
    #[serde(default)]
    pub channels: ChannelOrder,
    /// Rows with a visibility below this are not reported. 0..=1; default 0.05.
    #[serde(default = "min_score_default")]
    pub min_score: f32,
}

fn sixteen() -> usize {
    16
}

fn min_score_default() -> f32 {
    0.05
}

impl OnnxLandmarkParams {
    /// Default settings for the model at `model` with its sidecar `names`: clips of 16 frames
    /// at 224×224, ImageNet-normalised RGB, min score 0.05.
    pub fn new(model: impl Into<PathBuf>, names: impl Into<PathBuf>) -> Self {
        Self {
            model: model.into(),
            names: names.into(),
            clip_len: sixteen(),
            clip_layout: ClipLayout::default(),
            input_width: side_224(),
            input_height: side_224(),
            mean: IMAGENET_MEAN,
            std: IMAGENET_STD,
            channels: ChannelOrder::Rgb,
            min_score: min_score_default(),
        }
    }

    /// The per-frame input tensor these settings describe.
    pub fn input(&self) -> OnnxInput {
        OnnxInput {
            width: self.input_width,
            height: self.input_height,
            mean: self.mean,
            std: self.std,
            channels: self.channels,
        }
    }

    /// Checks every field (named `onnx_landmarks.*`).
    pub fn validate(&self) -> Result<(), CueParamError> {
        check_path("onnx_landmarks.model", &self.model)?;
        check_path("onnx_landmarks.names", &self.names)?;
        if !(1..=MAX_CLIP_LEN).contains(&self.clip_len) {
            return Err(invalid(
                "onnx_landmarks.clip_len",
                self.clip_len,
                &format!("1..={MAX_CLIP_LEN}"),
            ));
        }
        if !(self.min_score.is_finite() && (0.0..=1.0).contains(&self.min_score)) {
            return Err(invalid("onnx_landmarks.min_score", self.min_score, "0..=1"));
        }
        validate_input("onnx_landmarks", &self.input())
    }
}

fn check_path(field: &str, path: &std::path::Path) -> Result<(), CueParamError> {
    if path.as_os_str().is_empty() {
        Err(invalid(field, "\"\"", "the path of a file"))
    } else {
        Ok(())
    }
}

fn invalid(field: &str, value: impl ToString, allowed: &str) -> CueParamError {
    CueParamError::Invalid {
        field: field.to_owned(),
        value: value.to_string(),
        allowed: allowed.to_owned(),
    }
}
