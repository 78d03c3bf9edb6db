//! The degraded flag: whether a frame is too occluded or blurred to be informative.

use super::spec::ArtifactKind;

/// When a frame counts as degraded (see the module docs for the reasoning behind the defaults).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DegradedThresholds {
    /// Mask bits of the classes that hide the scene: a pixel with any of them counts as occluded.
    /// Default: bubbles, mucus, over- and underexposure, defocus and red-out.
    pub occluding_bits: u16,
    /// Degraded when occluded pixels make up at least this share of the frame, `[0, 1]`.
    /// Default 0.25.
    pub max_occluded_fraction: f32,
    /// Degraded when the projected motion during the shutter is at least this long, pixels.
    /// Default 8 px (1.7 % of the default 480-px-wide camera; scale it with the width).
    pub max_blur_px: f32,
}

impl Default for DegradedThresholds {
    fn default() -> Self {
        let occluding_bits = [
            ArtifactKind::Bubbles,
            ArtifactKind::Mucus,
            ArtifactKind::Overexposure,
            ArtifactKind::Underexposure,
            ArtifactKind::Defocus,
            ArtifactKind::RedOut,
        ]
        .iter()
        .fold(0, |bits, k| bits | k.mask_bit());
        DegradedThresholds {
            occluding_bits,
            max_occluded_fraction: 0.25,
            max_blur_px: 8.0,
        }
    }
}

/// Whether a frame with artifact `mask` (one entry per pixel, [`ArtifactKind::mask_bit`] bits)
/// and motion blur of `blur_px` pixels is degraded: occluding classes cover at least
/// `max_occluded_fraction` of the pixels, or the blur is at least `max_blur_px` long. Noise,
/// compression, specular highlights and motion blur bits never count as occlusion. An empty
/// mask is degraded only by blur.
pub fn is_degraded(mask: &[u16], blur_px: f32, thresholds: &DegradedThresholds) -> bool {
    if blur_px.is_finite() && blur_px >= thresholds.max_blur_px {
        return true;
    }
    if mask.is_empty() {
        return false;
    }
    let occluded = mask
        .iter()
        .filter(|&&m| m & thresholds.occluding_bits != 0)
        .count();
    occluded as f64 >= f64::from(thresholds.max_occluded_fraction) * mask.len() as f64
        && occluded > 0
}
