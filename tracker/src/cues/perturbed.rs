//! Ground-truth-perturbed cues: true depth and landmark labels, erred the way networks err.
//!
//! [`PerturbedCues`] reads the frame's [`CueTruth`] and emits what EndoOmni-like depth and
//! EndoMamba-like landmark networks would: depth up to a drifting scale and shift (or
//! disparity), resampled to the network's size, warped, blurred, noisy, with holes, and wrong
//! under artifacts; detections with distance- and size-dependent misses, false alarms,
//! temporally correlated position errors, identity swaps between siblings that last several
//! frames, and scores that collapse on degraded frames. Every parameter is in
//! [`PerturbedCueParams`] (the scenario's `[cues]`).
//!
//! Randomness: frame `index` draws from `seed::stream(seed, "cues.depth", index)` and
//! `seed::stream(seed, "cues.landmarks", index)`; the warp's plane waves from
//! `seed::stream(seed, "cues.depth.warp", 0)`. State (drift, latent miss and position errors,
//! the running swap episode) evolves frame to frame, so the same seed and the same sequence of
//! inputs give identical cues.

use std::collections::BTreeMap;

use bronchosim::anatomy::AirwayTree;
use bronchosim::artifacts::ArtifactKind;
use bronchosim::seed::{Stream, stream};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

use super::params::{CueParamError, DepthOutput, PerturbedCueParams};
use super::{
    CueError, CueInput, CueSource, CueTruth, Cues, DepthCue, DepthKind, LandmarkDetection,
};

/// The name [`PerturbedCues`] reports.
pub const SOURCE_NAME: &str = "perturbed";

/// Number of plane waves in the low-frequency depth warp.
const WARP_WAVES: usize = 4;

/// A depth ratio below which a neighbouring pixel counts as lumen wall, when measuring the
/// apparent size of a landmark's lumen in the true depth map.
const WALL_DEPTH_RATIO: f32 = 0.7;

/// Artifact classes that hide the scene from the detector (for coverage and local occlusion).
fn occluding_bits() -> u16 {
    [
        ArtifactKind::Bubbles,
        ArtifactKind::Mucus,
        ArtifactKind::RedOut,
        ArtifactKind::Overexposure,
        ArtifactKind::Underexposure,
    ]
    .iter()
    .fold(0, |m, k| m | k.mask_bit())
}

/// One plane wave of the warp: fixed frequency and phase, drifting amplitude.
#[derive(Clone, Debug)]
struct Wave {
    /// Cycles per image along normalised x and y.
    freq: [f64; 2],
    /// Phase, radians.
    phase: f64,
    /// Current coefficient (stationary standard deviation 1).
    coeff: f64,
}

/// Per-landmark latent state: standard-normal AR(1) processes.
#[derive(Clone, Copy, Debug)]
struct Latent {
    miss: f64,
    dx: f64,
    dy: f64,
}

/// A running identity swap between two sibling branches.
#[derive(Clone, Debug, PartialEq, Eq)]
struct Swap {
    a: String,
    b: String,
    frames_left: u32,
}

/// A [`CueSource`] that perturbs ground truth (see the module doc). Needs
/// [`CueInput::truth`].
#[derive(Clone, Debug)]
pub struct PerturbedCues {
    params: PerturbedCueParams,
    frame_width: u32,
    frame_height: u32,
    seed: u64,
    siblings: Vec<(String, String)>,
    last_index: Option<usize>,
    log_scale: f64,
    shift: f64,
    waves: Vec<Wave>,
    latent: BTreeMap<String, Latent>,
    swap: Option<Swap>,
    swap_onsets: usize,
}

/// AR(1) step with correlation `rho` and stationary standard deviation 1.
fn ar1(prev: Option<f64>, rho: f64, rng: &mut Stream) -> f64 {
    let e: f64 = StandardNormal.sample(rng);
    match prev {
        Some(p) => rho * p + (1.0 - rho * rho).max(0.0).sqrt() * e,
        None => e,
    }
}

/// The standard normal CDF (Abramowitz–Stegun 7.1.26, absolute error below 1.5e-7).
fn normal_cdf(x: f64) -> f64 {
    let z = x.abs() / std::f64::consts::SQRT_2;
    let t = 1.0 / (1.0 + 0.327_591_1 * z);
    let poly = t
        * (0.254_829_592
            + t * (-0.284_496_736
                + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    let erf = 1.0 - poly * (-z * z).exp();
    if x >= 0.0 {
        0.5 * (1.0 + erf)
    } else {
        0.5 * (1.0 - erf)
    }
}

/// A Poisson draw of mean `rate` (Knuth's product method), capped at `max`.
fn poisson(rate: f64, max: usize, rng: &mut Stream) -> usize {
    if rate <= 0.0 || max == 0 {
        return 0;
    }
    let threshold = (-rate).exp();
    let mut product: f64 = rng.random();
    let mut count = 0usize;
    while product > threshold && count < max {
        count += 1;
        product *= rng.random::<f64>();
    }
    count
}

fn logistic(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// Sibling pairs of a tree: named branches whose nearest named proper ancestor is the same
/// branch (so `RUL`/`RIB` under `RMB`, `RB1`/`RB2`/`RB3` under `RUL`, `RMB`/`LMB` under the
/// trachea). Each pair once, `(a, b)` with `a < b`, sorted.
pub fn sibling_pairs(tree: &AirwayTree) -> Vec<(String, String)> {
    let mut by_parent: BTreeMap<u32, Vec<String>> = BTreeMap::new();
    for b in tree.named_branches() {
        let Some(name) = b.name.clone() else { continue };
        let Some(parent) = b.parent.and_then(|p| tree.named_ancestor(p)) else {
            continue;
        };
        by_parent.entry(parent.id).or_default().push(name);
    }
    let mut pairs = Vec::new();
    for names in by_parent.values() {
        for (i, a) in names.iter().enumerate() {
            for b in &names[i + 1..] {
                pairs.push(ordered(a, b));
            }
        }
    }
    pairs.sort();
    pairs.dedup();
    pairs
}

fn ordered(a: &str, b: &str) -> (String, String) {
    if a <= b {
        (a.to_owned(), b.to_owned())
    } else {
        (b.to_owned(), a.to_owned())
    }
}

/// Frame-level statistics of the true depth the perturbation is scaled by.
struct DepthStats {
    mean_mm: f32,
    median_mm: f32,
    max_mm: f32,
}

/// Where one output column (or row) of the depth resampling reads the frame: the two bilinear
/// taps, the weight of the second, and the nearest pixel (for the artifact mask).
struct Tap {
    lo: usize,
    hi: usize,
    t: f32,
    nearest: usize,
}

fn depth_stats(depth_mm: &[f32]) -> Option<DepthStats> {
    let mut valid: Vec<f32> = depth_mm
        .iter()
        .copied()
        .filter(|z| z.is_finite() && *z > 0.0)
        .collect();
    if valid.is_empty() {
        return None;
    }
    let mean_mm = (valid.iter().map(|&z| f64::from(z)).sum::<f64>() / valid.len() as f64) as f32;
    let max_mm = valid.iter().copied().fold(0.0, f32::max);
    let mid = valid.len() / 2;
    let (_, median, _) = valid.select_nth_unstable_by(mid, f32::total_cmp);
    Some(DepthStats {
        mean_mm,
        median_mm: *median,
        max_mm,
    })
}

/// Separable Gaussian blur with clamped edges (no-op for `sigma < 0.05`).
fn gaussian_blur(values: &mut [f32], width: usize, height: usize, sigma: f64) {
    if sigma < 0.05 || values.is_empty() {
        return;
    }
    let radius = (3.0 * sigma).ceil() as usize;
    let kernel: Vec<f64> = (0..=2 * radius)
        .map(|k| {
            let d = k as f64 - radius as f64;
            (-(d * d) / (2.0 * sigma * sigma)).exp()
        })
        .collect();
    let norm: f64 = kernel.iter().sum();
    let kernel: Vec<f32> = kernel.iter().map(|k| (k / norm) as f32).collect();
    // Rows: pad each row by clamping, then a plain dot product per output pixel.
    let mut padded = vec![0.0f32; width + 2 * radius];
    for row in values.chunks_exact_mut(width) {
        let first = row[0];
        let last = row[width - 1];
        padded[..radius].fill(first);
        padded[radius..radius + width].copy_from_slice(row);
        padded[radius + width..].fill(last);
        for (out, window) in row.iter_mut().zip(padded.windows(2 * radius + 1)) {
            *out = window.iter().zip(&kernel).map(|(a, b)| a * b).sum();
        }
    }
    // Columns: each output row is a weighted sum of whole (clamped) input rows.
    let src = values.to_vec();
    let mut acc = vec![0.0f32; width];
    for (j, out_row) in values.chunks_exact_mut(width).enumerate() {
        acc.fill(0.0);
        for (k, &wk) in kernel.iter().enumerate() {
            let y = (j + k).saturating_sub(radius).min(height - 1);
            let in_row = &src[y * width..(y + 1) * width];
            for (a, &v) in acc.iter_mut().zip(in_row) {
                *a += wk * v;
            }
        }
        out_row.copy_from_slice(&acc);
    }
}

fn transpose(values: &[f32], width: usize, height: usize) -> Vec<f32> {
    let mut out = vec![0.0; values.len()];
    for j in 0..height {
        for i in 0..width {
            out[i * height + j] = values[j * width + i];
        }
    }
    out
}

/// Box mean of radius `r` (a square of side 2r + 1, clamped edges), separable.
fn box_blur(values: &[f32], width: usize, height: usize, r: usize) -> Vec<f32> {
    let pass = |src: &[f32], w: usize, h: usize| -> Vec<f32> {
        let mut out = vec![0.0; src.len()];
        for j in 0..h {
            let row = &src[j * w..(j + 1) * w];
            let mut prefix = Vec::with_capacity(w + 1);
            prefix.push(0.0f64);
            for v in row {
                let last = prefix.last().copied().unwrap_or(0.0);
                prefix.push(last + f64::from(*v));
            }
            for i in 0..w {
                let lo = i.saturating_sub(r);
                let hi = (i + r).min(w - 1);
                out[j * w + i] = ((prefix[hi + 1] - prefix[lo]) / (hi + 1 - lo) as f64) as f32;
            }
        }
        out
    };
    let rows = pass(values, width, height);
    let t = transpose(&rows, width, height);
    let cols = pass(&t, height, width);
    transpose(&cols, height, width)
}

impl PerturbedCues {
    /// A source for frames of `frame_width`×`frame_height` pixels, seeded by `seed`. Fails when
    /// a parameter is out of range (or the frame size is 0 or above 16384). Without siblings
    /// (see [`PerturbedCues::with_tree`]) no identity swaps happen.
    pub fn new(
        params: &PerturbedCueParams,
        frame_width: u32,
        frame_height: u32,
        seed: u64,
    ) -> Result<Self, CueParamError> {
        params.validate()?;
        for (field, v) in [("frame_width", frame_width), ("frame_height", frame_height)] {
            if v == 0 || v > 16384 {
                return Err(CueParamError::Invalid {
                    field: field.to_owned(),
                    value: v.to_string(),
                    allowed: "1..=16384 pixels".to_owned(),
                });
            }
        }
        let mut rng = stream(seed, "cues.depth.warp", 0);
        let waves = (0..WARP_WAVES)
            .map(|_| {
                let cycles = rng.random_range(0.5..2.0);
                let angle = rng.random_range(0.0..std::f64::consts::TAU);
                Wave {
                    freq: [cycles * angle.cos(), cycles * angle.sin()],
                    phase: rng.random_range(0.0..std::f64::consts::TAU),
                    coeff: 0.0,
                }
            })
            .collect();
        Ok(Self {
            params: params.clone(),
            frame_width,
            frame_height,
            seed,
            siblings: Vec::new(),
            last_index: None,
            log_scale: 0.0,
            shift: 0.0,
            waves,
            latent: BTreeMap::new(),
            swap: None,
            swap_onsets: 0,
        })
    }

    /// Sets the sibling pairs that may swap identities (replacing any set before); each pair
    /// is unordered, duplicates and self-pairs are dropped.
    pub fn with_siblings(mut self, pairs: Vec<(String, String)>) -> Self {
        let mut pairs: Vec<_> = pairs
            .into_iter()
            .filter(|(a, b)| a != b)
            .map(|(a, b)| ordered(&a, &b))
            .collect();
        pairs.sort();
        pairs.dedup();
        self.siblings = pairs;
        self
    }

    /// Sets the sibling pairs from the airway tree ([`sibling_pairs`]).
    pub fn with_tree(self, tree: &AirwayTree) -> Self {
        self.with_siblings(sibling_pairs(tree))
    }

    /// The parameters.
    pub fn params(&self) -> &PerturbedCueParams {
        &self.params
    }

    /// The sibling pairs that may swap.
    pub fn siblings(&self) -> &[(String, String)] {
        &self.siblings
    }

    /// The identity swap in force after the last frame, if any (for diagnostics and tests).
    pub fn active_swap(&self) -> Option<(&str, &str)> {
        self.swap.as_ref().map(|s| (s.a.as_str(), s.b.as_str()))
    }

    /// How many swap episodes have started so far.
    pub fn swap_onsets(&self) -> usize {
        self.swap_onsets
    }

    fn bad_input(reason: String) -> CueError {
        CueError::BadInput {
            source_name: SOURCE_NAME.to_owned(),
            reason,
        }
    }

    fn check_truth(&self, truth: &CueTruth<'_>) -> Result<(), CueError> {
        let n = self.frame_width as usize * self.frame_height as usize;
        if truth.depth_mm.len() != n {
            return Err(Self::bad_input(format!(
                "truth depth has {} pixels; the frame is {}×{} = {n}",
                truth.depth_mm.len(),
                self.frame_width,
                self.frame_height
            )));
        }
        if !truth.artifact_mask.is_empty() && truth.artifact_mask.len() != n {
            return Err(Self::bad_input(format!(
                "truth artifact mask has {} pixels; must be empty or {n}",
                truth.artifact_mask.len()
            )));
        }
        Ok(())
    }

    /// Advances scale, shift and warp drift by `gap` frames.
    fn drift_depth(&mut self, gap: Option<usize>, rng: &mut Stream) {
        let p = &self.params.depth;
        let rho = gap.map(|g| (-(g as f64) / p.drift_frames).exp());
        let prev = |v: f64| rho.map(|_| v);
        let r = rho.unwrap_or(0.0);
        self.log_scale =
            p.scale_drift * ar1(prev(self.log_scale / p.scale_drift.max(1e-12)), r, rng);
        self.shift = p.shift_drift * ar1(prev(self.shift / p.shift_drift.max(1e-12)), r, rng);
        for w in &mut self.waves {
            w.coeff = ar1(prev(w.coeff), r, rng);
        }
    }

    /// The perturbed depth cue, or `None` when the truth has no valid depth.
    fn depth_cue(&self, truth: &CueTruth<'_>, rng: &mut Stream) -> Option<DepthCue> {
        let p = &self.params.depth;
        let stats = depth_stats(truth.depth_mm)?;
        let (fw, fh) = (self.frame_width as usize, self.frame_height as usize);
        let (w, h) = (p.width as usize, p.height as usize);
        let filled: Vec<f32> = truth
            .depth_mm
            .iter()
            .map(|&z| {
                if z.is_finite() && z > 0.0 {
                    z
                } else {
                    stats.max_mm
                }
            })
            .collect();
        // Resample (bilinear) and read the artifact mask (nearest) at the output grid.
        let mut z = vec![0.0f32; w * h];
        let mut mask = vec![
            0u16;
            if truth.artifact_mask.is_empty() {
                0
            } else {
                w * h
            }
        ];
        // The sample positions of a column (or row) are the same on every row (column): taps,
        // weight and nearest pixel once per output column and once per output row.
        let taps = |out: usize, size: usize| -> Vec<Tap> {
            (0..out)
                .map(|i| {
                    let x = ((i as f64 + 0.5) * size as f64 / out as f64 - 0.5)
                        .clamp(0.0, (size - 1) as f64);
                    let lo = x.floor() as usize;
                    Tap {
                        lo,
                        hi: (lo + 1).min(size - 1),
                        t: (x - lo as f64) as f32,
                        nearest: (x.round() as usize).min(size - 1),
                    }
                })
                .collect()
        };
        let (xs, ys) = (taps(w, fw), taps(h, fh));
        for (j, y) in ys.iter().enumerate() {
            let (top_row, bottom_row) = (&filled[y.lo * fw..], &filled[y.hi * fw..]);
            let z_row = &mut z[j * w..(j + 1) * w];
            for (zk, x) in z_row.iter_mut().zip(&xs) {
                let top = top_row[x.lo] * (1.0 - x.t) + top_row[x.hi] * x.t;
                let bottom = bottom_row[x.lo] * (1.0 - x.t) + bottom_row[x.hi] * x.t;
                *zk = top * (1.0 - y.t) + bottom * y.t;
            }
            if !mask.is_empty() {
                let mask_row = &truth.artifact_mask[y.nearest * fw..];
                for (m, x) in mask[j * w..(j + 1) * w].iter_mut().zip(&xs) {
                    *m = mask_row[x.nearest];
                }
            }
        }
        // Plausible but wrong depth under artifacts.
        if mask.iter().any(|&m| m != 0) {
            let smear_r = p.mucus_smear_px.round() as usize;
            let smeared = (smear_r > 0).then(|| box_blur(&z, w, h, smear_r));
            let (bubble, mucus, spec, red) = (
                ArtifactKind::Bubbles.mask_bit(),
                ArtifactKind::Mucus.mask_bit(),
                ArtifactKind::Specular.mask_bit(),
                ArtifactKind::RedOut.mask_bit(),
            );
            for (k, (zk, &m)) in z.iter_mut().zip(&mask).enumerate() {
                if m & mucus != 0
                    && let Some(s) = &smeared
                {
                    *zk = s[k];
                }
                if m & spec != 0 {
                    *zk *= p.specular_depth_frac as f32;
                }
                if m & bubble != 0 {
                    *zk = zk.min(p.bubble_depth_frac as f32 * stats.median_mm);
                }
                if m & red != 0 {
                    *zk = p.red_out_depth_frac as f32 * stats.median_mm;
                }
            }
        }
        let gain = if truth.degraded { p.degraded_gain } else { 1.0 };
        // Low-frequency warp, normalised so that its standard deviation is `warp_amplitude`.
        if p.warp_amplitude > 0.0 {
            let norm = (2.0 / WARP_WAVES as f64).sqrt() * p.warp_amplitude * gain;
            // cos(X + Y) = cos X cos Y − sin X sin Y: per-column and per-row tables.
            let tau = std::f64::consts::TAU;
            let cols: Vec<Vec<(f64, f64)>> = self
                .waves
                .iter()
                .map(|wv| {
                    (0..w)
                        .map(|i| {
                            let a = tau * wv.freq[0] * (i as f64 + 0.5) / w as f64 + wv.phase;
                            (a.cos(), a.sin())
                        })
                        .collect()
                })
                .collect();
            let rows: Vec<Vec<(f64, f64)>> = self
                .waves
                .iter()
                .map(|wv| {
                    (0..h)
                        .map(|j| {
                            let a = tau * wv.freq[1] * (j as f64 + 0.5) / h as f64;
                            (wv.coeff * a.cos(), wv.coeff * a.sin())
                        })
                        .collect()
                })
                .collect();
            for j in 0..h {
                let row: [(f64, f64); WARP_WAVES] = std::array::from_fn(|k| rows[k][j]);
                for (i, zk) in z[j * w..(j + 1) * w].iter_mut().enumerate() {
                    // The waves summed in order; the sign of a zero start cannot reach `exp`.
                    let mut s = -0.0f64;
                    for (c, r) in cols.iter().zip(&row) {
                        s += c[i].0 * r.0 - c[i].1 * r.1;
                    }
                    *zk *= (norm * s).exp() as f32;
                }
            }
        }
        let blur = p.blur_px
            + p.motion_blur_gain * f64::from(truth.blur_px.max(0.0)) * w as f64 / fw as f64;
        gaussian_blur(&mut z, w, h, blur);
        if p.noise > 0.0 {
            let sigma = p.noise * gain;
            for zk in &mut z {
                let e: f64 = StandardNormal.sample(rng);
                *zk *= (sigma * e).exp() as f32;
            }
        }
        let a = self.log_scale.exp() as f32;
        let b = self.shift as f32;
        let (kind, values): (DepthKind, Vec<f32>) = match p.output {
            DepthOutput::Depth => (
                DepthKind::Relative,
                z.iter().map(|&zk| a * zk / stats.mean_mm + b).collect(),
            ),
            DepthOutput::Disparity => (
                DepthKind::Disparity,
                z.iter()
                    .map(|&zk| a * stats.mean_mm / zk.max(1e-3) + b)
                    .collect(),
            ),
        };
        let mut values = values;
        // Holes: discs at uniform positions, as many as cover `hole_fraction` on average.
        if p.hole_fraction > 0.0 {
            let r = p.hole_radius_px;
            let expected = p.hole_fraction * (w * h) as f64 / (std::f64::consts::PI * r * r);
            let count =
                expected.floor() as usize + usize::from(rng.random::<f64>() < expected.fract());
            let ri = r.ceil() as i64;
            for _ in 0..count {
                let cx = rng.random_range(0.0..w as f64);
                let cy = rng.random_range(0.0..h as f64);
                for dy in -ri..=ri {
                    for dx in -ri..=ri {
                        let (x, y) = (cx.floor() as i64 + dx, cy.floor() as i64 + dy);
                        let d2 = (x as f64 + 0.5 - cx).powi(2) + (y as f64 + 0.5 - cy).powi(2);
                        if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h && d2 <= r * r {
                            values[y as usize * w + x as usize] = f32::NAN;
                        }
                    }
                }
            }
        }
        Some(DepthCue {
            width: p.width,
            height: p.height,
            values,
            kind,
        })
    }

    /// Apparent lumen radius around a landmark in the true depth, pixels: along 8 directions,
    /// the distance to the first pixel nearer than [`WALL_DEPTH_RATIO`] × the landmark's depth
    /// (or to the image border), averaging the middle two of the eight.
    pub(super) fn apparent_radius_px(
        &self,
        depth_mm: &[f32],
        u: usize,
        v: usize,
        z_mm: f32,
    ) -> f64 {
        let (fw, fh) = (self.frame_width as i64, self.frame_height as i64);
        let limit = fw.max(fh) / 2;
        let mut radii: Vec<f64> = Vec::with_capacity(8);
        for (dx, dy) in [
            (1, 0),
            (-1, 0),
            (0, 1),
            (0, -1),
            (1, 1),
            (1, -1),
            (-1, 1),
            (-1, -1),
        ] {
            let step = if dx != 0 && dy != 0 {
                std::f64::consts::SQRT_2
            } else {
                1.0
            };
            let mut k = 1;
            while k <= limit {
                let (x, y) = (u as i64 + dx * k, v as i64 + dy * k);
                if x < 0 || y < 0 || x >= fw || y >= fh {
                    break;
                }
                let d = depth_mm[(y * fw + x) as usize];
                if !(d.is_finite() && d > 0.0) || d < WALL_DEPTH_RATIO * z_mm {
                    break;
                }
                k += 1;
            }
            radii.push(k as f64 * step);
        }
        radii.sort_by(f64::total_cmp);
        0.5 * (radii[3] + radii[4])
    }

    fn landmark_cues(
        &mut self,
        truth: &CueTruth<'_>,
        gap: Option<usize>,
        rng: &mut Stream,
    ) -> Vec<LandmarkDetection> {
        let p = self.params.landmarks.clone();
        let (fw, fh) = (self.frame_width, self.frame_height);
        let wf = f64::from(fw);
        let n = fw as usize * fh as usize;
        let occluding = occluding_bits();
        let coverage = if truth.artifact_mask.is_empty() {
            0.0
        } else {
            truth
                .artifact_mask
                .iter()
                .filter(|&&m| m & occluding != 0)
                .count() as f64
                / n as f64
        };
        let severity = if truth.degraded {
            1.0
        } else {
            (coverage / p.collapse_coverage).min(1.0)
        };
        let median_mm = depth_stats(truth.depth_mm).map_or(0.0, |s| s.median_mm);
        let rho = gap.map(|g| (-(g as f64) / p.correlation_frames).exp());
        let r = rho.unwrap_or(0.0);

        let mut detections = Vec::new();
        let mut invisible: Vec<&str> = Vec::new();
        for label in &truth.labels.landmarks {
            // Every landmark's latent state advances every frame, seen or not, so that the
            // draws do not depend on which landmarks happen to be visible.
            let prev = rho.and_then(|_| self.latent.get(&label.branch).copied());
            let lat = Latent {
                miss: ar1(prev.map(|l| l.miss), r, rng),
                dx: ar1(prev.map(|l| l.dx), r, rng),
                dy: ar1(prev.map(|l| l.dy), r, rng),
            };
            self.latent.insert(label.branch.clone(), lat);
            let u_score: f64 = rng.random();
            let in_image = label.u.is_finite()
                && label.v.is_finite()
                && label.u >= -0.5
                && label.v >= -0.5
                && label.u < fw as f32 - 0.5
                && label.v < fh as f32 - 0.5;
            if !(label.visible && in_image) {
                invisible.push(&label.branch);
                continue;
            }
            let (pu, pv) = (
                (label.u.round().max(0.0) as usize).min(fw as usize - 1),
                (label.v.round().max(0.0) as usize).min(fh as usize - 1),
            );
            let k = pv * fw as usize + pu;
            let z_px = truth.depth_mm[k];
            let z_mm = if z_px.is_finite() && z_px > 0.0 {
                z_px
            } else {
                median_mm
            };
            let radius_frac = if z_mm > 0.0 {
                self.apparent_radius_px(truth.depth_mm, pu, pv, z_mm) / wf
            } else {
                0.0
            };
            let p_dist =
                logistic((f64::from(z_mm) - p.miss_distance_mm) / p.miss_distance_softness_mm);
            let p_size = logistic((p.min_apparent_frac - radius_frac) / p.apparent_softness_frac);
            let p_miss = 1.0 - (1.0 - p.miss_base) * (1.0 - p_dist) * (1.0 - p_size);
            let missed = normal_cdf(lat.miss) < p_miss;
            let local_occluded = truth
                .artifact_mask
                .get(k)
                .is_some_and(|&m| m & occluding != 0);
            let sev = if local_occluded { 1.0 } else { severity };
            let mut score = if missed {
                0.05 + 0.4 * u_score
            } else {
                0.7 + 0.3 * u_score
            };
            score *= 1.0 - p.degraded_collapse * sev;
            let sigma = p.position_noise_frac * wf * (1.0 + (p.degraded_position_gain - 1.0) * sev);
            detections.push(LandmarkDetection {
                branch: label.branch.clone(),
                score: score as f32,
                u: (f64::from(label.u) + sigma * lat.dx).clamp(0.0, f64::from(fw - 1)) as f32,
                v: (f64::from(label.v) + sigma * lat.dy).clamp(0.0, f64::from(fh - 1)) as f32,
            });
        }
        // False alarms: a Poisson number of invisible landmarks at random places; those of the
        // clear view collapse with the frame, the garbage of degradation does not.
        let collapse = 1.0 - p.degraded_collapse * severity;
        for (rate, score_gain) in [
            (p.false_alarm_rate, collapse),
            (p.degraded_false_alarm_rate * severity, 1.0),
        ] {
            let count = poisson(rate, invisible.len(), rng);
            for _ in 0..count {
                let pick = rng.random_range(0..invisible.len());
                let name = invisible.swap_remove(pick);
                let radius = 0.45 * wf * rng.random::<f64>().sqrt();
                let angle = rng.random_range(0.0..std::f64::consts::TAU);
                let score = (0.5 + 0.4 * rng.random::<f64>()) * score_gain;
                let cx = (wf - 1.0) * 0.5;
                let cy = (f64::from(fh) - 1.0) * 0.5;
                detections.push(LandmarkDetection {
                    branch: name.to_owned(),
                    score: score as f32,
                    u: (cx + radius * angle.cos()).clamp(0.0, wf - 1.0) as f32,
                    v: (cy + radius * angle.sin()).clamp(0.0, f64::from(fh - 1)) as f32,
                });
            }
        }
        self.apply_swaps(truth, &p, &mut detections, rng);
        detections
    }

    /// Starts, applies and ends identity-swap episodes.
    fn apply_swaps(
        &mut self,
        truth: &CueTruth<'_>,
        p: &super::params::LandmarkNoiseParams,
        detections: &mut [LandmarkDetection],
        rng: &mut Stream,
    ) {
        let onset_draw: f64 = rng.random();
        let pick_draw: f64 = rng.random();
        let length_draw: f64 = rng.random();
        if self.swap.is_none() {
            let visible = |name: &str| {
                truth
                    .labels
                    .landmarks
                    .iter()
                    .any(|l| l.visible && l.branch == name)
            };
            let eligible: Vec<&(String, String)> = self
                .siblings
                .iter()
                .filter(|(a, b)| visible(a) || visible(b))
                .collect();
            if !eligible.is_empty() && onset_draw < p.swap_onset {
                let idx = ((pick_draw * eligible.len() as f64) as usize).min(eligible.len() - 1);
                let (a, b) = eligible[idx].clone();
                // Geometric length with mean `swap_mean_frames` (at least 1 frame).
                let frames = if p.swap_mean_frames <= 1.0 {
                    1
                } else {
                    let q = 1.0 - 1.0 / p.swap_mean_frames;
                    1 + ((1.0 - length_draw).ln() / q.ln()).floor().clamp(0.0, 1e6) as u32
                };
                self.swap = Some(Swap {
                    a,
                    b,
                    frames_left: frames,
                });
                self.swap_onsets += 1;
            }
        }
        if let Some(swap) = &mut self.swap {
            for d in detections.iter_mut() {
                if d.branch == swap.a {
                    d.branch.clone_from(&swap.b);
                } else if d.branch == swap.b {
                    d.branch.clone_from(&swap.a);
                }
            }
            swap.frames_left -= 1;
            if swap.frames_left == 0 {
                self.swap = None;
            }
        }
    }
}

impl CueSource for PerturbedCues {
    fn name(&self) -> &str {
        SOURCE_NAME
    }

    fn needs_rgb(&self) -> bool {
        // Every cue is derived from the ground truth (depth, labels, masks, blur length).
        false
    }

    fn cues(&mut self, input: &CueInput<'_>) -> Result<Cues, CueError> {
        let truth = input.truth.ok_or_else(|| CueError::NeedsTruth {
            source_name: SOURCE_NAME.to_owned(),
        })?;
        self.check_truth(&truth)?;
        let gap = self
            .last_index
            .map(|last| input.index.saturating_sub(last).max(1));
        self.last_index = Some(input.index);
        let index = input.index as u64;
        let mut depth_rng = stream(self.seed, "cues.depth", index);
        self.drift_depth(gap, &mut depth_rng);
        let depth = if self.params.depth.enabled {
            self.depth_cue(&truth, &mut depth_rng)
        } else {
            None
        };
        let mut landmark_rng = stream(self.seed, "cues.landmarks", index);
        let landmarks = if self.params.landmarks.enabled {
            self.landmark_cues(&truth, gap, &mut landmark_rng)
        } else {
            Vec::new()
        };
        Ok(Cues { depth, landmarks })
    }
}
