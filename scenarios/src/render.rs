//! The `[render]` section: which renderer, at what size, which channels, and the exposure.

use serde::{Deserialize, Serialize};

use crate::error::Problem;

/// Which renderer makes the frames.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// The CPU reference ray caster (always available).
    #[default]
    Cpu,
    /// The wgpu renderer (needs the `gpu` feature and an adapter).
    Gpu,
}

/// A per-frame image channel of a dataset (DESIGN.md, "File formats").
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Channel {
    /// `rgb/`: 8-bit sRGB with artifacts.
    Rgb,
    /// `clean/`: the same frame without artifacts.
    Clean,
    /// `depth/`: z-depth in millimetres.
    Depth,
    /// `normals/`: camera-frame surface normals.
    Normals,
    /// `ids/`: 16-bit branch id per pixel.
    Ids,
    /// `masks/`: one bit per artifact kind per pixel.
    Masks,
}

impl Channel {
    /// Every channel, in the order datasets list them.
    pub const ALL: [Channel; 6] = [
        Channel::Rgb,
        Channel::Clean,
        Channel::Depth,
        Channel::Normals,
        Channel::Ids,
        Channel::Masks,
    ];
}

/// How the exposure's sub-frames are made (see `scenarios/README.md`, `[render]`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SubframeSource {
    /// The clean frame reprojected through its own depth to each sub-frame pose
    /// (`bronchosim::artifacts::warp_exposure`): no render per sub-frame.
    #[default]
    Warp,
    /// Every sub-frame rendered at its pose: exact parallax and lighting, one render each.
    Render,
}

fn all_channels() -> Vec<Channel> {
    Channel::ALL.to_vec()
}

fn one() -> u32 {
    1
}

/// Most sub-frames per frame.
pub const MAX_SUBFRAMES: u32 = 64;

/// The `[render]` section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RenderSpec {
    /// `cpu` (default) or `gpu`.
    #[serde(default)]
    pub backend: Backend,
    /// Width of every written image, pixels; the camera is scaled to it. Absent: the camera's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub width: Option<u32>,
    /// Height of every written image, pixels (given together with `width`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub height: Option<u32>,
    /// The channels to render and write (default all six).
    #[serde(default = "all_channels")]
    pub channels: Vec<Channel>,
    /// Exposure time of each frame, seconds: motion during it blurs the frame. At most one
    /// frame interval; 0 (default) gives sharp frames.
    #[serde(default)]
    pub shutter_s: f64,
    /// Renderings averaged over the exposure (1 = no blur; 2 to 64 sample the motion).
    #[serde(default = "one")]
    pub subframes: u32,
    /// How the sub-frames are made: `warp` (default) or `render`.
    #[serde(default)]
    pub subframe_source: SubframeSource,
}

impl Default for RenderSpec {
    fn default() -> Self {
        Self {
            backend: Backend::Cpu,
            width: None,
            height: None,
            channels: all_channels(),
            shutter_s: 0.0,
            subframes: 1,
            subframe_source: SubframeSource::Warp,
        }
    }
}

impl RenderSpec {
    /// Checks the section on its own; the exposure against the frame rate is checked with the
    /// camera (see `Scenario`'s validation).
    pub fn validate(&self) -> Result<(), Problem> {
        match (self.width, self.height) {
            (Some(_), None) | (None, Some(_)) => {
                let missing = if self.width.is_none() {
                    "width"
                } else {
                    "height"
                };
                return Err(Problem::MissingKey {
                    field: format!("render.{missing}"),
                    hint: "give `width` and `height` together".to_owned(),
                });
            }
            _ => {}
        }
        // The sides a camera may have anywhere (`[camera]`, camera.json, `render --width`).
        let sides = bronchosim::camera::Camera::SIDE_PX;
        for (field, v) in [("width", self.width), ("height", self.height)] {
            if let Some(v) = v
                && !sides.contains(&v)
            {
                return Err(Problem::OutOfRange {
                    field: format!("render.{field}"),
                    value: v.to_string(),
                    allowed: format!("{} to {} pixels", sides.start(), sides.end()),
                });
            }
        }
        if self.channels.is_empty() {
            return Err(Problem::OutOfRange {
                field: "render.channels".to_owned(),
                value: "[]".to_owned(),
                allowed: "a non-empty list from rgb, clean, depth, normals, ids, masks".to_owned(),
            });
        }
        for (i, c) in self.channels.iter().enumerate() {
            if self.channels[..i].contains(c) {
                return Err(Problem::OutOfRange {
                    field: format!("render.channels[{i}]"),
                    value: format!("{c:?}").to_lowercase(),
                    allowed: "each channel at most once".to_owned(),
                });
            }
        }
        if !(self.shutter_s.is_finite() && self.shutter_s >= 0.0) {
            return Err(Problem::OutOfRange {
                field: "render.shutter_s".to_owned(),
                value: self.shutter_s.to_string(),
                allowed: "0 to one frame interval (1 / camera.fps) seconds".to_owned(),
            });
        }
        if !(1..=MAX_SUBFRAMES).contains(&self.subframes) {
            return Err(Problem::OutOfRange {
                field: "render.subframes".to_owned(),
                value: self.subframes.to_string(),
                allowed: format!("1 to {MAX_SUBFRAMES}"),
            });
        }
        Ok(())
    }

    /// The written image size, if the section sets one.
    pub fn size(&self) -> Option<(u32, u32)> {
        self.width.zip(self.height)
    }
}
