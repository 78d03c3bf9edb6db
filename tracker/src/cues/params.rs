//! The scenario's `[cues]` section: how ground truth is perturbed into network-like cues.
//!
//! Every field has a default (so `[cues]` may be empty or absent) and a documented range that
//! [`PerturbedCueParams::validate`] checks. The defaults are calibrated on clean frames of a
//! grown adult airway (see the module tests): depth AbsRel after a least-squares scale-and-shift
//! fit of about 0.08 (EndoOmni reports 0.034–0.097 zero-shot) and a landmark F1 of about 0.9
//! (EndoMamba reports about 0.96 after fine-tuning on real video; simulated cues are kept a
//! little worse so that the tracker is not tested against a better detector than it will get).
//!
//! Measured with the defaults by `cargo test -p bronchosim-tracker --lib
//! cues::tests::defaults_are_calibrated -- --nocapture` (adult airway seed 7, 0.9 mm mesh, 30
//! clean 128×128 frames along trachea → RMB → RIB): AbsRel 0.086 and 0.070 for cue seeds 1 and
//! 2 (mean 0.078); landmark F1 0.911 (precision 0.956, recall 0.871) over the frames seen ten
//! times with seed 3. Misses dominate the recall: from the upper trachea the paper's
//! visibility rule already counts RMB, LMB, RUL and RIB as visible at 120–150 mm, where a
//! detector often fails.

use serde::{Deserialize, Serialize};

/// The `[cues]` section: perturbation of depth and of landmarks, each switchable on its own.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PerturbedCueParams {
    /// `[cues.depth]`: the relative depth map (EndoOmni-like).
    pub depth: DepthNoiseParams,
    /// `[cues.landmarks]`: the landmark detections (EndoMamba-like).
    pub landmarks: LandmarkNoiseParams,
}

/// What the depth cue's values are affine in.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DepthOutput {
    /// Relative depth: `value = a·z + b` ([`super::DepthKind::Relative`]).
    #[default]
    Depth,
    /// Relative disparity: `value = a/z + b` ([`super::DepthKind::Disparity`]), what
    /// Depth-Anything-style models output.
    Disparity,
}

/// `[cues.depth]`: how the true depth map is turned into a network's relative depth.
///
/// The pipeline, in order: resample to `width`×`height` (bilinear, no-hit pixels read as the
/// frame's farthest depth); replace depth under artifact masks by plausible but wrong depth
/// (bubbles and specular highlights read as near surfaces, mucus as a smear, red-out as a flat
/// near wall); multiply by a smooth low-frequency warp; blur; multiply by per-pixel noise; map
/// to `a·z/z̄ + b` (or `a·z̄/z + b` for disparity, `z̄` the frame's mean depth) with a drifting
/// log-scale `ln a` and shift `b`; punch holes (NaN).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DepthNoiseParams {
    /// Whether to emit a depth cue at all (`false`: [`super::Cues::depth`] is `None`).
    pub enabled: bool,
    /// `"depth"` or `"disparity"`.
    pub output: DepthOutput,
    /// Columns of the emitted map (the network's input size; EndoOmni uses 378). 1..=4096.
    pub width: u32,
    /// Rows of the emitted map. 1..=4096.
    pub height: u32,
    /// Stationary standard deviation of the per-frame log-scale `ln a` (a random walk pulled
    /// back to 0 over `drift_frames`). 0..=2.
    pub scale_drift: f64,
    /// Stationary standard deviation of the per-frame shift `b`, in units of the normalised
    /// values (which are about 1). 0..=2.
    pub shift_drift: f64,
    /// Correlation time of scale, shift and warp drift, frames (`exp(−1/drift_frames)` is the
    /// frame-to-frame correlation). 1..=10000.
    pub drift_frames: f64,
    /// Standard deviation of the low-frequency multiplicative warp `ln(z'/z)` over the image
    /// (a sum of a few random plane waves of 0.5–2 cycles per image). 0..=1.
    pub warp_amplitude: f64,
    /// Gaussian blur of the map, standard deviation in output pixels (networks smooth edges).
    /// 0..=50.
    pub blur_px: f64,
    /// Standard deviation of the per-pixel multiplicative noise. 0..=1.
    pub noise: f64,
    /// Share of pixels left without an estimate (NaN), in small round holes. 0..=0.5.
    pub hole_fraction: f64,
    /// Hole radius, output pixels. 0.5..=100.
    pub hole_radius_px: f64,
    /// Depth a bubble reads at, as a share of the frame's median true depth (a near surface).
    /// 0.01..=1.
    pub bubble_depth_frac: f64,
    /// Depth a specular highlight reads at, as a share of the true depth there. 0.01..=1.
    pub specular_depth_frac: f64,
    /// Box-smear radius of depth under mucus, output pixels. 0..=200.
    pub mucus_smear_px: f64,
    /// Depth of the whole frame under red-out (wall contact), as a share of the frame's median
    /// true depth. 0.01..=1.
    pub red_out_depth_frac: f64,
    /// Gain on warp and noise on degraded frames (`truth.degraded`). 1..=20.
    pub degraded_gain: f64,
    /// Extra blur per pixel of motion blur, as a share of the blur length (scaled to the output
    /// size). 0..=2.
    pub motion_blur_gain: f64,
}

impl Default for DepthNoiseParams {
    fn default() -> Self {
        Self {
            enabled: true,
            output: DepthOutput::Depth,
            width: 378,
            height: 378,
            scale_drift: 0.1,
            shift_drift: 0.05,
            drift_frames: 30.0,
            warp_amplitude: 0.11,
            blur_px: 2.0,
            noise: 0.05,
            hole_fraction: 0.002,
            hole_radius_px: 2.0,
            bubble_depth_frac: 0.2,
            specular_depth_frac: 0.6,
            mucus_smear_px: 12.0,
            red_out_depth_frac: 0.1,
            degraded_gain: 3.0,
            motion_blur_gain: 0.5,
        }
    }
}

/// `[cues.landmarks]`: how the true landmark labels are turned into a detector's output.
///
/// Per visible landmark the detector misses with a probability that rises with distance (true
/// depth at the landmark pixel) and falls with the lumen's apparent size (measured in the true
/// depth map around the landmark); misses and position errors are temporally correlated (each
/// landmark keeps a latent AR(1) state), as a video model's are. False alarms name invisible
/// landmarks. Sibling branches swap identities for episodes of several frames. Under
/// degradation, scores collapse and positions wander, and a few confident false alarms
/// (garbage) appear.
///
/// What is emitted: every visible landmark (a miss is emitted with a low score, 0.05–0.45,
/// a detection with 0.7–1.0, both before any collapse) and the false alarms; an absent
/// landmark means score 0.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LandmarkNoiseParams {
    /// Whether to emit landmark detections at all (`false`: none).
    pub enabled: bool,
    /// Miss probability of a near, large, clearly visible landmark. 0..=1.
    pub miss_base: f64,
    /// Distance (true depth at the landmark pixel, mm) at which the distance term of the miss
    /// probability reaches one half. 0.1..=1000.
    pub miss_distance_mm: f64,
    /// Width of the logistic distance ramp, mm. 0.1..=1000.
    pub miss_distance_softness_mm: f64,
    /// Apparent lumen radius (share of image width) at which the size term of the miss
    /// probability reaches one half. 0..=1.
    pub min_apparent_frac: f64,
    /// Width of the logistic size ramp, share of image width. 0.001..=1.
    pub apparent_softness_frac: f64,
    /// Correlation time of each landmark's miss and position error, frames. 1..=10000.
    pub correlation_frames: f64,
    /// Expected false alarms per frame (each names a random invisible landmark). 0..=20.
    pub false_alarm_rate: f64,
    /// Per-axis standard deviation of the position error, share of image width (3 % default).
    /// 0..=1.
    pub position_noise_frac: f64,
    /// Probability per frame that an identity-swap episode starts between two sibling branches
    /// of which at least one is visible (when no episode is running). 0..=1.
    pub swap_onset: f64,
    /// Mean length of a swap episode, frames (geometric). 1..=10000.
    pub swap_mean_frames: f64,
    /// How far scores fall on a fully degraded frame: `score · (1 − degraded_collapse)`. 0..=1.
    pub degraded_collapse: f64,
    /// Share of the image covered by occluding artifacts (bubbles, mucus, red-out, over- and
    /// underexposure) at which a frame counts as fully degraded for the detector. 0.01..=1.
    pub collapse_coverage: f64,
    /// Gain on the position noise on a fully degraded frame. 1..=50.
    pub degraded_position_gain: f64,
    /// Expected confident false alarms per fully degraded frame (scaled by the degradation
    /// severity): garbage that does not collapse, naming random invisible landmarks. 0..=20.
    pub degraded_false_alarm_rate: f64,
}

impl Default for LandmarkNoiseParams {
    fn default() -> Self {
        Self {
            enabled: true,
            miss_base: 0.03,
            miss_distance_mm: 135.0,
            miss_distance_softness_mm: 15.0,
            min_apparent_frac: 0.012,
            apparent_softness_frac: 0.004,
            correlation_frames: 5.0,
            false_alarm_rate: 0.1,
            position_noise_frac: 0.03,
            swap_onset: 0.02,
            swap_mean_frames: 6.0,
            degraded_collapse: 0.8,
            collapse_coverage: 0.3,
            degraded_position_gain: 4.0,
            degraded_false_alarm_rate: 0.2,
        }
    }
}

/// A `[cues]` field out of range.
#[derive(Debug, thiserror::Error)]
pub enum CueParamError {
    /// The field, the value found and what is allowed.
    #[error("[cues] field `{field}` is {value}: allowed {allowed}")]
    Invalid {
        /// Dotted field name (`depth.noise`).
        field: String,
        /// The value found.
        value: String,
        /// The allowed range.
        allowed: String,
    },
}

fn check_f64(field: &str, v: f64, lo: f64, hi: f64) -> Result<(), CueParamError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(CueParamError::Invalid {
            field: field.to_owned(),
            value: v.to_string(),
            allowed: format!("{lo}..={hi}"),
        })
    }
}

fn check_u32(field: &str, v: u32, lo: u32, hi: u32) -> Result<(), CueParamError> {
    if (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(CueParamError::Invalid {
            field: field.to_owned(),
            value: v.to_string(),
            allowed: format!("{lo}..={hi}"),
        })
    }
}

impl PerturbedCueParams {
    /// Checks every field against its documented range; the error names the first bad field
    /// (dotted, `depth.noise`), its value and the range.
    pub fn validate(&self) -> Result<(), CueParamError> {
        self.depth.validate()?;
        self.landmarks.validate()
    }
}

impl DepthNoiseParams {
    /// Checks every field against its documented range (fields named `depth.*`).
    pub fn validate(&self) -> Result<(), CueParamError> {
        check_u32("depth.width", self.width, 1, 4096)?;
        check_u32("depth.height", self.height, 1, 4096)?;
        for (field, v, lo, hi) in [
            ("depth.scale_drift", self.scale_drift, 0.0, 2.0),
            ("depth.shift_drift", self.shift_drift, 0.0, 2.0),
            ("depth.drift_frames", self.drift_frames, 1.0, 10000.0),
            ("depth.warp_amplitude", self.warp_amplitude, 0.0, 1.0),
            ("depth.blur_px", self.blur_px, 0.0, 50.0),
            ("depth.noise", self.noise, 0.0, 1.0),
            ("depth.hole_fraction", self.hole_fraction, 0.0, 0.5),
            ("depth.hole_radius_px", self.hole_radius_px, 0.5, 100.0),
            ("depth.bubble_depth_frac", self.bubble_depth_frac, 0.01, 1.0),
            (
                "depth.specular_depth_frac",
                self.specular_depth_frac,
                0.01,
                1.0,
            ),
            ("depth.mucus_smear_px", self.mucus_smear_px, 0.0, 200.0),
            (
                "depth.red_out_depth_frac",
                self.red_out_depth_frac,
                0.01,
                1.0,
            ),
            ("depth.degraded_gain", self.degraded_gain, 1.0, 20.0),
            ("depth.motion_blur_gain", self.motion_blur_gain, 0.0, 2.0),
        ] {
            check_f64(field, v, lo, hi)?;
        }
        Ok(())
    }
}

impl LandmarkNoiseParams {
    /// Checks every field against its documented range (fields named `landmarks.*`).
    pub fn validate(&self) -> Result<(), CueParamError> {
        for (field, v, lo, hi) in [
            ("landmarks.miss_base", self.miss_base, 0.0, 1.0),
            (
                "landmarks.miss_distance_mm",
                self.miss_distance_mm,
                0.1,
                1000.0,
            ),
            (
                "landmarks.miss_distance_softness_mm",
                self.miss_distance_softness_mm,
                0.1,
                1000.0,
            ),
            (
                "landmarks.min_apparent_frac",
                self.min_apparent_frac,
                0.0,
                1.0,
            ),
            (
                "landmarks.apparent_softness_frac",
                self.apparent_softness_frac,
                0.001,
                1.0,
            ),
            (
                "landmarks.correlation_frames",
                self.correlation_frames,
                1.0,
                10000.0,
            ),
            (
                "landmarks.false_alarm_rate",
                self.false_alarm_rate,
                0.0,
                20.0,
            ),
            (
                "landmarks.position_noise_frac",
                self.position_noise_frac,
                0.0,
                1.0,
            ),
            ("landmarks.swap_onset", self.swap_onset, 0.0, 1.0),
            (
                "landmarks.swap_mean_frames",
                self.swap_mean_frames,
                1.0,
                10000.0,
            ),
            (
                "landmarks.degraded_collapse",
                self.degraded_collapse,
                0.0,
                1.0,
            ),
            (
                "landmarks.collapse_coverage",
                self.collapse_coverage,
                0.01,
                1.0,
            ),
            (
                "landmarks.degraded_position_gain",
                self.degraded_position_gain,
                1.0,
                50.0,
            ),
            (
                "landmarks.degraded_false_alarm_rate",
                self.degraded_false_alarm_rate,
                0.0,
                20.0,
            ),
        ] {
            check_f64(field, v, lo, hi)?;
        }
        Ok(())
    }
}
