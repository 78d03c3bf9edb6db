//! How good a run's cues are: depth AbsRel after a scale-and-shift fit, landmark precision,
//! recall and F1, against ground truth. Used to calibrate [`super::PerturbedCues`] and written
//! into every run's metrics so that the calibration is visible.
//!
//! Definitions:
//! - **AbsRel** of a frame ([`absrel_after_fit`]): the cue is sampled (nearest) at every frame
//!   pixel with true depth `z > 0` and a finite cue value `v`; for relative depth, `ẑ = a·v + b`
//!   with `a`, `b` the least-squares fit of `a·v + b` to `z`; for disparity, `a·v + b` is
//!   fitted to `1/z` and `ẑ = 1/(a·v + b)` (a non-positive fitted disparity counts as an error
//!   of 1, as if `ẑ = 0`). AbsRel = mean over those pixels of `|ẑ − z| / z`. A run's AbsRel is
//!   the mean over frames.
//! - **Landmark matching** ([`landmark_counts`]): a detection with score ≥
//!   [`LANDMARK_SCORE_THRESHOLD`] is a positive. A positive is a true positive when its branch
//!   is visible in the truth and lies within [`LANDMARK_MATCH_RADIUS_FRAC`] × image width of
//!   the true position, otherwise a false positive; each visible true landmark without a
//!   matching positive is a false negative. Precision, recall and F1 pool the counts over
//!   frames.
//! - **Clean frames**: not degraded, motion blur under 1 pixel, and no artifact bit set but
//!   sensor noise, compression and the sub-pixel blur of the normal exposure (every real video
//!   has those; a network's published accuracy is measured on such frames). The
//!   calibration figures ([`CueQuality::depth_absrel`], [`CueQuality::landmark_f1`]) use clean
//!   frames only; the `_all` variants use every frame.

use serde::{Deserialize, Serialize};

use bronchosim::artifacts::ArtifactKind;
use bronchosim::labels::FrameLabels;

use super::{CueTruth, Cues, DepthCue, DepthKind, LandmarkDetection};

/// A detection with at least this score counts as a positive.
pub const LANDMARK_SCORE_THRESHOLD: f32 = 0.5;

/// A positive matches its true landmark within this share of the image width.
pub const LANDMARK_MATCH_RADIUS_FRAC: f64 = 0.1;

/// Motion blur (pixels) below which a frame can still count as clean.
pub const CLEAN_MAX_BLUR_PX: f32 = 1.0;

/// AbsRel of a depth cue after the least-squares scale-and-shift fit (module doc), against
/// true depth of a `width`×`height` frame. `None` when the sizes disagree or fewer than two
/// pixels have both a true depth and a finite cue value.
pub fn absrel_after_fit(cue: &DepthCue, depth_mm: &[f32], width: u32, height: u32) -> Option<f64> {
    let (fw, fh) = (width as usize, height as usize);
    let (cw, ch) = (cue.width as usize, cue.height as usize);
    if fw * fh != depth_mm.len() || fw * fh == 0 || cw * ch != cue.values.len() || cw * ch == 0 {
        return None;
    }
    // Frame pixel x covers normalised position (x + 0.5)/W; the cue pixel covering it is
    // floor((x + 0.5)·w/W).
    let col: Vec<usize> = (0..fw)
        .map(|x| (((x as f64 + 0.5) * cw as f64 / fw as f64) as usize).min(cw - 1))
        .collect();
    let mut pairs: Vec<(f64, f64)> = Vec::with_capacity(fw * fh);
    for y in 0..fh {
        let cy = (((y as f64 + 0.5) * ch as f64 / fh as f64) as usize).min(ch - 1);
        for (x, &cx) in col.iter().enumerate() {
            let z = depth_mm[y * fw + x];
            let v = cue.values[cy * cw + cx];
            if z.is_finite() && z > 0.0 && v.is_finite() {
                pairs.push((f64::from(v), f64::from(z)));
            }
        }
    }
    if pairs.len() < 2 {
        return None;
    }
    let target = |z: f64| match cue.kind {
        DepthKind::Relative => z,
        DepthKind::Disparity => 1.0 / z,
    };
    let n = pairs.len() as f64;
    let mean_v = pairs.iter().map(|p| p.0).sum::<f64>() / n;
    let mean_t = pairs.iter().map(|p| target(p.1)).sum::<f64>() / n;
    let (mut svv, mut svt) = (0.0, 0.0);
    for &(v, z) in &pairs {
        svv += (v - mean_v) * (v - mean_v);
        svt += (v - mean_v) * (target(z) - mean_t);
    }
    let a = if svv > 0.0 { svt / svv } else { 0.0 };
    let b = mean_t - a * mean_v;
    let sum: f64 = pairs
        .iter()
        .map(|&(v, z)| {
            let fit = a * v + b;
            let z_hat = match cue.kind {
                DepthKind::Relative => fit,
                DepthKind::Disparity if fit > 0.0 => 1.0 / fit,
                DepthKind::Disparity => return 1.0,
            };
            (z_hat - z).abs() / z
        })
        .sum();
    Some(sum / n)
}

/// True positives, false positives and false negatives of one frame's detections.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LandmarkCounts {
    /// Positives on a visible landmark within the match radius.
    pub true_positives: usize,
    /// Other positives.
    pub false_positives: usize,
    /// Visible landmarks without a matching positive.
    pub false_negatives: usize,
}

impl std::ops::AddAssign for LandmarkCounts {
    fn add_assign(&mut self, o: Self) {
        self.true_positives += o.true_positives;
        self.false_positives += o.false_positives;
        self.false_negatives += o.false_negatives;
    }
}

impl LandmarkCounts {
    /// `tp / (tp + fp)`, `None` without positives.
    pub fn precision(&self) -> Option<f64> {
        let d = self.true_positives + self.false_positives;
        (d > 0).then(|| self.true_positives as f64 / d as f64)
    }

    /// `tp / (tp + fn)`, `None` without visible landmarks.
    pub fn recall(&self) -> Option<f64> {
        let d = self.true_positives + self.false_negatives;
        (d > 0).then(|| self.true_positives as f64 / d as f64)
    }

    /// `2 tp / (2 tp + fp + fn)`, `None` when all three are 0.
    pub fn f1(&self) -> Option<f64> {
        let d = 2 * self.true_positives + self.false_positives + self.false_negatives;
        (d > 0).then(|| 2.0 * self.true_positives as f64 / d as f64)
    }
}

/// Matches one frame's detections against its labels (module doc) on a frame `width` wide.
pub fn landmark_counts(
    detections: &[LandmarkDetection],
    labels: &FrameLabels,
    width: u32,
) -> LandmarkCounts {
    let radius = LANDMARK_MATCH_RADIUS_FRAC * f64::from(width);
    let visible = |name: &str| {
        labels
            .landmarks
            .iter()
            .find(|l| l.visible && l.branch == name && l.u.is_finite() && l.v.is_finite())
    };
    let mut counts = LandmarkCounts::default();
    let mut matched: Vec<&str> = Vec::new();
    for d in detections {
        if !(d.score >= LANDMARK_SCORE_THRESHOLD && d.u.is_finite() && d.v.is_finite()) {
            continue;
        }
        let hit = visible(&d.branch).is_some_and(|l| {
            let (du, dv) = (f64::from(d.u - l.u), f64::from(d.v - l.v));
            (du * du + dv * dv).sqrt() <= radius
        });
        if hit && !matched.contains(&d.branch.as_str()) {
            counts.true_positives += 1;
            matched.push(&d.branch);
        } else {
            counts.false_positives += 1;
        }
    }
    counts.false_negatives = labels
        .landmarks
        .iter()
        .filter(|l| l.visible && l.u.is_finite() && l.v.is_finite())
        .filter(|l| !matched.contains(&l.branch.as_str()))
        .count();
    counts
}

/// Artifact bits a clean frame may carry: sensor noise, compression and motion blur (whose
/// length is bounded by [`CLEAN_MAX_BLUR_PX`] instead).
pub fn clean_bits() -> u16 {
    ArtifactKind::Noise.mask_bit()
        | ArtifactKind::Compression.mask_bit()
        | ArtifactKind::MotionBlur.mask_bit()
}

/// Whether a frame counts as clean for the calibration figures (module doc).
pub fn is_clean(truth: &CueTruth<'_>) -> bool {
    let allowed = clean_bits();
    !truth.degraded
        && truth.artifact_mask.iter().all(|&m| m & !allowed == 0)
        && truth.blur_px.abs() < CLEAN_MAX_BLUR_PX
}

#[derive(Clone, Debug, Default, PartialEq)]
struct Tally {
    frames: usize,
    absrel_sum: f64,
    absrel_frames: usize,
    landmarks: LandmarkCounts,
}

impl Tally {
    fn absrel(&self) -> Option<f64> {
        (self.absrel_frames > 0).then(|| self.absrel_sum / self.absrel_frames as f64)
    }
}

/// Cue quality accumulated over a run, on clean frames (the calibration figures) and on all.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CueQuality {
    clean: Tally,
    all: Tally,
}

/// [`CueQuality`]'s figures, for a run's metrics file. `None` (JSON `null`) where undefined.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CueQualitySummary {
    /// Frames seen.
    pub frames: usize,
    /// Clean frames seen.
    pub clean_frames: usize,
    /// Mean AbsRel over clean frames with a depth cue.
    pub depth_absrel: Option<f64>,
    /// Mean AbsRel over all frames with a depth cue.
    pub depth_absrel_all: Option<f64>,
    /// Landmark precision on clean frames.
    pub landmark_precision: Option<f64>,
    /// Landmark recall on clean frames.
    pub landmark_recall: Option<f64>,
    /// Landmark F1 on clean frames.
    pub landmark_f1: Option<f64>,
    /// Landmark F1 on all frames.
    pub landmark_f1_all: Option<f64>,
    /// Pooled counts on clean frames.
    pub landmark_counts: LandmarkCounts,
    /// Pooled counts on all frames.
    pub landmark_counts_all: LandmarkCounts,
}

impl CueQuality {
    /// Nothing seen yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one frame: its cues, its truth, and the frame size.
    pub fn add_frame(&mut self, cues: &Cues, truth: &CueTruth<'_>, width: u32, height: u32) {
        let absrel = cues
            .depth
            .as_ref()
            .and_then(|d| absrel_after_fit(d, truth.depth_mm, width, height));
        let counts = landmark_counts(&cues.landmarks, truth.labels, width);
        let clean = is_clean(truth);
        for (tally, take) in [(&mut self.all, true), (&mut self.clean, clean)] {
            if !take {
                continue;
            }
            tally.frames += 1;
            if let Some(a) = absrel {
                tally.absrel_sum += a;
                tally.absrel_frames += 1;
            }
            tally.landmarks += counts;
        }
    }

    /// Frames added.
    pub fn frames(&self) -> usize {
        self.all.frames
    }

    /// Clean frames added.
    pub fn clean_frames(&self) -> usize {
        self.clean.frames
    }

    /// Mean AbsRel over clean frames with a depth cue.
    pub fn depth_absrel(&self) -> Option<f64> {
        self.clean.absrel()
    }

    /// Mean AbsRel over all frames with a depth cue.
    pub fn depth_absrel_all(&self) -> Option<f64> {
        self.all.absrel()
    }

    /// Landmark F1 on clean frames.
    pub fn landmark_f1(&self) -> Option<f64> {
        self.clean.landmarks.f1()
    }

    /// Landmark precision on clean frames.
    pub fn landmark_precision(&self) -> Option<f64> {
        self.clean.landmarks.precision()
    }

    /// Landmark recall on clean frames.
    pub fn landmark_recall(&self) -> Option<f64> {
        self.clean.landmarks.recall()
    }

    /// Landmark F1 on all frames.
    pub fn landmark_f1_all(&self) -> Option<f64> {
        self.all.landmarks.f1()
    }

    /// Pooled landmark counts on clean frames.
    pub fn landmark_counts(&self) -> LandmarkCounts {
        self.clean.landmarks
    }

    /// Pooled landmark counts on all frames.
    pub fn landmark_counts_all(&self) -> LandmarkCounts {
        self.all.landmarks
    }

    /// Every figure, for the run's metrics.
    pub fn summary(&self) -> CueQualitySummary {
        CueQualitySummary {
            frames: self.frames(),
            clean_frames: self.clean_frames(),
            depth_absrel: self.depth_absrel(),
            depth_absrel_all: self.depth_absrel_all(),
            landmark_precision: self.landmark_precision(),
            landmark_recall: self.landmark_recall(),
            landmark_f1: self.landmark_f1(),
            landmark_f1_all: self.landmark_f1_all(),
            landmark_counts: self.landmark_counts(),
            landmark_counts_all: self.landmark_counts_all(),
        }
    }
}
