//! Visual artifacts of bronchoscopy video, the EAD classes.
//!
//! Each artifact is driven by an event from a scenario's `[[artifacts]]` list: a kind, when it
//! happens (a scripted start and duration, or a random rate), how strong it is, and optionally
//! where in the image. This module holds that description as plain serde data
//! ([`ArtifactEvent`]) with its range checks, fixes each kind's bit in a frame's artifact
//! mask ([`ArtifactKind::mask_bit`]), resolves the events into a seeded timeline
//! ([`ArtifactSchedule`]) and draws them onto clean frames ([`apply`]).
//!
//! # Per frame
//! 1. [`ArtifactSchedule::active_at`] lists what is active; [`ArtifactSchedule::shutter_s`]
//!    says how long the shutter stays open.
//! 2. If the shutter is open for a while, the caller makes sub-frames at poses along the true
//!    motion and averages them in linear light: either the clean frame warped through its depth
//!    to each pose ([`warp_exposure`], no render per sub-frame) or rendered sub-frames averaged
//!    with [`accumulate_subframes`]. It measures the blur with [`blur_length_px`], so the blur
//!    agrees with the poses.
//! 3. [`apply`] draws the rest onto the sharp clean frame (which is also written as the paired
//!    clean rendering) in this order, each stage seeing the result of the ones before:
//!    motion blur (the accumulated frame replaces the sharp one) → specular highlights → bubbles
//!    on the wall → defocus → red-out → bubbles on the lens → mucus → over-, then underexposure →
//!    sensor noise → compression. Wall, optics, lens, sensor, encoder: the order light takes.
//!
//! # Masks
//! A kind's bit is set exactly where its stage changed the pixel's bytes, so a clean and an
//! artifact frame differ only where the mask is non-zero. Noise and compression touch every
//! pixel they act on and set their bit there; motion blur sets its bit where the blurred frame
//! differs from the sharp one. A `region` limits a stage to the pixels whose centres lie in it.
//!
//! Exposure is modelled as a curve that blows out (or crushes) only the pixels the changed gain
//! pushes past the sensor's range, so its mask is the saturated or black area (EAD's
//! "saturation" class), not the whole frame.
//!
//! # Randomness
//! Geometry (bubble centres and radii, mucus blob outlines, highlight patches) is drawn once per
//! occurrence from `seed::stream(seed, "artifacts.<kind>", occurrence)`, so it persists and
//! moves smoothly across the frames of one occurrence (`phase`). Sensor noise is drawn per frame
//! and row from `(seed, frame_index, occurrence, row)`. Every pixel is a pure function of these,
//! so results are byte-identical at any thread count.
//!
//! # Degraded frames
//! [`is_degraded`] with [`DegradedThresholds::default`]: a frame is degraded when the occluding
//! classes (bubbles, mucus, over- and underexposure, defocus, red-out) cover at least 25 % of
//! its pixels, or the projected motion during the shutter is at least 8 px (at the default
//! 480-px-wide camera). Noise, compression and specular highlights alone never degrade a frame:
//! a network still sees the anatomy through them. Wall contact (red-out over the whole frame) is
//! always degraded. The 25 % follows the share of frames removed as uninformative from the
//! PANSv2 test videos (about 35 %, `REFERENCE.md`): a quarter of the view hidden is where depth
//! and landmark cues start to fail.

mod blur;
mod degraded;
mod schedule;
mod spec;
mod synth;

pub use blur::{accumulate_subframes, blur_length_px, blur_length_px_from_rays, warp_exposure};
pub use degraded::{DegradedThresholds, is_degraded};
pub use schedule::{ActiveArtifact, ArtifactError, ArtifactSchedule, MAX_FLIGHT_S};
pub use spec::{ArtifactEvent, ArtifactKind, ArtifactSpecError, Occurrence};
pub use synth::{
    ArtifactInput, Degraded, FOCUS_NEAR_MM, apply, apply_with_thresholds, defocus_radius_px,
    jpeg_quality,
};

#[cfg(test)]
mod tests;
