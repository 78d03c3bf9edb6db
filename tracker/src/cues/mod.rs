//! Cues: what the tracker is told about each frame.
//!
//! PANSv2 localises from two network outputs per frame: a *relative* depth map (metric depth up
//! to an unknown scale and shift, or disparity — what Depth-Anything-style models such as
//! EndoOmni give) and *landmark detections* (per named branch, a visibility score and the image
//! position of the branch's furthest visible centerline point). Every source of cues — ground
//! truth perturbed the way real networks err, or ONNX models on the RGB frames — sits behind
//! [`CueSource`], so the tracker never knows which one feeds it.
//!
//! Positions are pixels of the *frame* camera (OpenCV convention: pixel (0, 0) has its centre
//! at (0, 0), u right, v down), whatever resolution the network works at internally; a depth map
//! may have its own size (the network's output) and is sampled by normalised image position.
//!
//! Sources and figures here:
//! - [`PerturbedCues`] (`"perturbed"`): ground truth erred the way networks err, every knob in
//!   the scenario's `[cues]` section ([`PerturbedCueParams`]), seeded;
//! - [`CueQuality`]: depth AbsRel after a scale-and-shift fit and landmark precision, recall
//!   and F1 over a run, for the run's metrics ([`CueQualitySummary`]);
//! - `onnx::OnnxDepthCue` (`"onnx-depth"`) and `onnx::OnnxLandmarkCue` (`"onnx-landmarks"`),
//!   feature `onnx`: networks on the RGB frames, set up by [`OnnxDepthParams`] and
//!   [`OnnxLandmarkParams`] (plain data, always compiled, so a scenario can name them);
//! - [`CombinedCues`]: depth from one source, landmarks from another.

use bronchosim::labels::FrameLabels;

#[cfg(feature = "onnx")]
pub mod onnx;
mod onnx_combine;
mod onnx_params;
mod params;
mod perturbed;
mod quality;
#[cfg(test)]
mod tests;

pub use onnx_combine::CombinedCues;
pub use onnx_params::{
    ChannelOrder, ClipLayout, IMAGENET_MEAN, IMAGENET_STD, MAX_CLIP_LEN, MAX_INPUT_SIDE,
    OnnxDepthParams, OnnxInput, OnnxLandmarkParams,
};
pub use params::{
    CueParamError, DepthNoiseParams, DepthOutput, LandmarkNoiseParams, PerturbedCueParams,
};
pub use perturbed::{PerturbedCues, SOURCE_NAME as PERTURBED_SOURCE_NAME, sibling_pairs};
pub use quality::{
    CLEAN_MAX_BLUR_PX, CueQuality, CueQualitySummary, LANDMARK_MATCH_RADIUS_FRAC,
    LANDMARK_SCORE_THRESHOLD, LandmarkCounts, absrel_after_fit, is_clean, landmark_counts,
};

/// How the values of a [`DepthCue`] relate to metric depth `z` (mm).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DepthKind {
    /// `value = a·z + b` for an unknown `a > 0` and `b`: relative depth.
    Relative,
    /// `value = a/z + b` for an unknown `a > 0` and `b`: relative disparity (near is large).
    Disparity,
}

/// A relative depth map, as a depth network outputs it.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthCue {
    /// Columns of `values`.
    pub width: u32,
    /// Rows of `values`.
    pub height: u32,
    /// Row-major values; a non-finite value is a hole (no estimate at that pixel). Pixel
    /// (i, j) of this map covers the same normalised image position as frame pixel
    /// `((i + 0.5) · W / width − 0.5, (j + 0.5) · H / height − 0.5)`.
    pub values: Vec<f32>,
    /// Whether `values` are affine in depth or in inverse depth.
    pub kind: DepthKind,
}

/// One landmark detection: the detector's belief that a named branch is visible, and where.
#[derive(Clone, Debug, PartialEq)]
pub struct LandmarkDetection {
    /// The branch's anatomical name, as in the airway (`"RB9"`, `"RIB"`).
    pub branch: String,
    /// Visibility score in [0, 1].
    pub score: f32,
    /// Horizontal position, frame pixels.
    pub u: f32,
    /// Vertical position, frame pixels.
    pub v: f32,
}

/// Everything a cue source says about one frame. An empty `landmarks` list and a `None` depth
/// are both allowed: the tracker then works with what is left, or marks the frame failed.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Cues {
    /// Relative depth, if the source estimates it.
    pub depth: Option<DepthCue>,
    /// Landmark detections, at most one per branch name.
    pub landmarks: Vec<LandmarkDetection>,
}

/// An RGB frame as the camera delivers it: 8-bit sRGB, row-major, 3 bytes a pixel.
#[derive(Clone, Copy, Debug)]
pub struct RgbFrame<'a> {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `width · height · 3` bytes.
    pub pixels: &'a [u8],
}

/// Ground truth that a simulated source may perturb. Real sources (ONNX models on recorded
/// video) never get one; the tracker never sees it.
#[derive(Clone, Copy, Debug)]
pub struct CueTruth<'a> {
    /// Metric z-depth of the frame, mm, row-major at the frame's size; 0 where no wall was hit.
    pub depth_mm: &'a [f32],
    /// The frame's ground-truth labels (landmarks exactly as the paper defines them).
    pub labels: &'a FrameLabels,
    /// Per-pixel artifact bits ([`bronchosim::artifacts::ArtifactKind::mask_bit`]), row-major
    /// at the frame's size; empty when the frame has no artifacts.
    pub artifact_mask: &'a [u16],
    /// Motion-blur length of the frame, pixels (0 for a sharp frame).
    pub blur_px: f32,
    /// Whether the frame counts as degraded (the generator's documented thresholds).
    pub degraded: bool,
}

/// What a cue source is given for frame `index`.
#[derive(Clone, Copy, Debug)]
pub struct CueInput<'a> {
    /// Frame number from the start of the video.
    pub index: usize,
    /// Time of the frame, seconds.
    pub t_s: f64,
    /// The most recent frames, oldest first; the last one is this frame. Holds up to
    /// [`CueSource::clip_len`] frames (fewer at the start of a video).
    pub clip: &'a [RgbFrame<'a>],
    /// Ground truth, for simulated sources only.
    pub truth: Option<CueTruth<'a>>,
}

impl<'a> CueInput<'a> {
    /// This frame (the last of the clip), if there is one.
    pub fn frame(&self) -> Option<&RgbFrame<'a>> {
        self.clip.last()
    }
}

/// Why a cue source could not make cues for a frame. The tracker treats every such error as a
/// failed frame and goes on with the next.
#[derive(Debug, thiserror::Error)]
pub enum CueError {
    /// The source needs ground truth and the input has none.
    #[error("cue source `{source_name}` needs ground truth, and this input has none")]
    NeedsTruth {
        /// The source's name.
        source_name: String,
    },
    /// The input does not fit the source (frame size, missing frame, truth of the wrong size).
    #[error("cue source `{source_name}` cannot use this input: {reason}")]
    BadInput {
        /// The source's name.
        source_name: String,
        /// What is wrong, and what was expected.
        reason: String,
    },
    /// The model behind the source failed or produced unusable output (wrong shape, a score
    /// out of range).
    #[error("cue source `{source_name}` failed: {reason}")]
    Model {
        /// The source's name.
        source_name: String,
        /// What went wrong.
        reason: String,
    },
    /// The model's output held NaN or infinite values. Kept apart from [`CueError::Model`]
    /// because a model that does this on every frame is broken rather than unlucky, and the
    /// callers refuse it as bad input (scenarios/README.md, "ONNX cues").
    #[error("cue source `{source_name}` failed: {reason}")]
    NonFinite {
        /// The source's name.
        source_name: String,
        /// How many values, where the first is, and the model file.
        reason: String,
    },
}

impl CueError {
    /// The name of the source that failed.
    pub fn source_name(&self) -> &str {
        match self {
            CueError::NeedsTruth { source_name }
            | CueError::BadInput { source_name, .. }
            | CueError::Model { source_name, .. }
            | CueError::NonFinite { source_name, .. } => source_name,
        }
    }

    /// Whether the model output non-finite values ([`CueError::NonFinite`]).
    pub fn is_non_finite(&self) -> bool {
        matches!(self, CueError::NonFinite { .. })
    }
}

/// A source of per-frame cues. Called once per frame, in frame order; a source may keep state
/// between frames (drifting scale, persisting identity swaps, a clip buffer of its own).
pub trait CueSource: Send {
    /// A short name for messages and metrics (`"perturbed"`, `"onnx"`).
    fn name(&self) -> &str;
    /// How many recent frames [`CueInput::clip`] should hold (1 for a single-frame model, 16
    /// for a video model).
    fn clip_len(&self) -> usize {
        1
    }
    /// Whether the source looks at the frames' pixels. A simulated source that perturbs the
    /// ground truth alone says `false`, and the simulator may then skip what only the pixels
    /// show (sub-frame motion blur). Default `true`.
    fn needs_rgb(&self) -> bool {
        true
    }
    /// The cues for one frame.
    fn cues(&mut self, input: &CueInput<'_>) -> Result<Cues, CueError>;
}
