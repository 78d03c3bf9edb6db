//! One line of `frames.jsonl`.

use serde::{Deserialize, Serialize};

/// A landmark as `frames.jsonl` lists it: the paper's definition (visible when any centerline
/// point of the branch is in view, unoccluded and in range; `u`, `v` the projection of the
/// furthest visible one, frame pixels). Invisible landmarks have `u = v = 0`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LandmarkRecord {
    /// The branch's anatomical name.
    pub branch: String,
    /// Whether it is visible.
    pub visible: bool,
    /// Horizontal pixel position.
    pub u: f32,
    /// Vertical pixel position.
    pub v: f32,
}

/// Everything a training pipeline needs to know about one frame besides its images.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameRecord {
    /// Frame number from 0.
    pub index: usize,
    /// Time, seconds from the start of the flight.
    pub t: f64,
    /// Name of the branch the camera is in (`null` when it has no name).
    pub branch: Option<String>,
    /// Whether the frame counts as degraded (thresholds in `bronchosim::artifacts`).
    pub degraded: bool,
    /// Artifact classes active in the frame, as scenario files name them.
    pub artifacts: Vec<String>,
    /// Motion-blur length, pixels (the projected motion over the exposure).
    pub blur_px: f32,
    /// Whether the tip touches the wall (scripted contact).
    pub wall_contact: bool,
    /// Every named branch's landmark.
    pub landmarks: Vec<LandmarkRecord>,
}

impl FrameRecord {
    /// The record as one `frames.jsonl` line, with its newline.
    pub fn to_line(&self) -> String {
        let mut line = serde_json::to_string(self).unwrap_or_default();
        line.push('\n');
        line
    }
}
