//! The tracker's settings: the `[tracker]` section of a scenario.
//!
//! Every field has a default (see [`TrackerParams::default`] and the field docs), so a scenario
//! names only what it changes; unknown fields are rejected so that a misspelt setting is an
//! error rather than silently ignored. [`TrackerParams::validate`] checks every range and names
//! the field, the value and what is allowed.

use serde::{Deserialize, Serialize};

/// Settings of the PANSv2 tracker ([`crate::tracker::Tracker`]).
///
/// The cost is `alpha_depth · L_depth + alpha_landmarks · L_landmark + alpha_centerline ·
/// L_centerline` (see [`crate::cost`] for each term and its units); a term that is switched off
/// or has no cue this frame is left out of the sum.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackerParams {
    /// Weight of the depth term `1 − NCC` (range 0..2). Default 1.
    pub alpha_depth: f64,
    /// Weight of the landmark term (score-weighted mean distance in image diagonals, range
    /// 0..about 1). Default 2: a landmark 5 % of the diagonal off costs as much as an NCC
    /// drop of 0.1.
    pub alpha_landmarks: f64,
    /// Weight of the centerline term (negative log of the paper's Gaussian product: 0.5 at
    /// `d = r/2` or at 30° off the branch axis). Default 0.01: a weak prior that keeps the
    /// estimate in the lumen without pulling a scope that really is off-axis onto the axis.
    /// Measured on suite `paper10`, pansv2 over all ten patients (see `docs/benchmarks.md`):
    /// SR-5 0.776 at 0.02, 0.791 at 0.01, 0.792 at 0.005; 0.01 keeps the gain with less spread
    /// between patients (patient-07: 0.80, 0.79, 0.71), and 0.005 lets the perfect-cue flight
    /// of the unit tests lag 5.5 mm behind in the right main bronchus.
    pub alpha_centerline: f64,
    /// Use the depth term. Default true.
    pub use_depth: bool,
    /// Use the landmark term. Default true.
    pub use_landmarks: bool,
    /// Use the centerline term. Default true.
    pub use_centerline: bool,
    /// Re-initialise automatically after a failure (PANSv2's module). Default true.
    pub reinit: bool,
    /// Failure threshold on the final cost (the paper's τ): a frame whose optimised cost is
    /// above it is failed. Default 0.35: about four times the largest final cost measured while
    /// tracking with perfect cues (≤ 0.09 over the unit tests' flights, re-initialised frames
    /// included; 0.004–0.06 on ordinary frames), and below the cost of a view of the wrong
    /// branch, where missed landmarks alone cost `alpha_landmarks · missing_landmark_penalty`
    /// = 1. Noisy cues raise the cost at the truth; re-tune `tau` for them.
    pub tau: f64,
    /// Columns of the depth grid the cost renders and compares (1..=256). Default 16, chosen
    /// by measurement (see [`crate::cost`]).
    pub cost_width: u32,
    /// Rows of that grid (1..=256). Default 16.
    pub cost_height: u32,
    /// How much a grid cell whose depth cue varies inside it counts in the depth correlation
    /// (≥ 0 and finite; 0 = every cell counts fully, the paper's plain NCC). A cell weighs
    /// `1 / (1 + (s / (depth_cell_spread · S))²)`, `s` the cue's standard deviation over the
    /// cell's pixels and `S` that of the cell means over the frame, so a cell whose inside
    /// varies as much as `depth_cell_spread` times the whole frame's spread counts half. Why:
    /// the cue enters as each cell's box mean, the candidate's render as one ray through the
    /// cell's centre. Where a cell straddles the edge of the far lumen the two disagree at any
    /// pose, and which side the ray falls on flips with small pose changes; those cells then
    /// decide the correlation, and an estimate lagging behind the scope in the trachea fits
    /// them as well as the truth. Default 0.5: on suite `paper10` (pansv2, whole-cell cue) 0.5,
    /// 0.7, 1 and 1.5 gave SR-5 / SR-10 0.848 / 0.936, 0.847 / 0.935, 0.849 / 0.940 and 0.848 /
    /// 0.942, against 0.827 / 0.928 unweighted; of those, 0.5 alone holds every bound of suite
    /// `ci` (1 leaves `onnx-depth` at SR-5 0.847). See `docs/benchmarks.md`, sessions 12 and 13.
    pub depth_cell_spread: f64,
    /// Side of the box at each grid cell's centre whose cue pixels give the cell's depth value,
    /// as a fraction of the cell's side (0 < f ≤ 1; 1 = the whole cell, the box mean of the
    /// first versions). A cell whose box holds no finite cue pixel (a cue coarser than the
    /// box, or a hole there) takes the whole cell's mean. Why: the candidate is rendered as
    /// one ray through the cell's centre, so the cue nearest that centre is what it should be
    /// compared with; a small box still averages a network's pixel noise. The weights of
    /// `depth_cell_spread` still measure the whole cell. Default 0.25 (4 × 4 of a 256-pixel
    /// cue's 16 × 16 per cell): on suite `paper10` (pansv2) SR-5 / SR-10 0.848 / 0.936 → 0.862
    /// / 0.940 against the whole cell. See `docs/benchmarks.md`, session 13.
    pub depth_cue_box: f64,
    /// Frames over which landmark detections vote for the branch-level location (1..=100).
    /// Default 5.
    pub vote_window: usize,
    /// Detections with a lower score are ignored by the cost and the vote (0..=1). Default 0.5.
    pub min_landmark_score: f32,
    /// Most cost evaluations of one Powell search (≥ 10). Default 60, chosen by measurement
    /// with the grid (see [`crate::cost`]).
    pub max_evaluations: usize,
    /// Powell's relative step tolerance (scipy's `xtol`; > 0 and < 1). Default 1e-3: line
    /// searches stop at about 10 % of their step, far finer than the 5 mm success bound.
    pub xtol: f64,
    /// Powell's cost decrease that ends a search (scipy's `ftol`; > 0 and < 1). Powell
    /// minimises `cost + 1`, so this is in effect an *absolute* tolerance on the cost (scipy's
    /// rule is relative, which near a perfect fit, cost ≈ 0, would never stop). Default 2e-4.
    pub ftol: f64,
    /// Absolute floor of each Powell line search's step tolerance, in increment units (mm, or
    /// lever units of 0.1°·10 mm; [`crate::powell::PowellOptions::line_abs_tol`]; ≥ 0 and
    /// finite). Default 0.02: a fiftieth of a millimetre, far below the 5 mm success bound;
    /// scipy's 1e-11 spends dozens of evaluations on a coordinate that needs no change.
    pub line_tol: f64,
    /// Start each search from the better (by cost) of the previous estimate and a
    /// constant-velocity prediction from the last two estimates. Default true.
    pub motion_model: bool,
    /// Centre the translation part of the motion prior (`alpha_motion`) on the
    /// constant-velocity prediction's position even when the search starts from the held
    /// estimate (needs `motion_model`; `false`: centred on the search's start; rotation is
    /// always centred on the start). Default true: a prior centred on the held pose ratchets
    /// the estimate's speed down along directions the cues barely observe (see
    /// the [`crate::tracker`] module). Measured on suite `paper10`, pansv2 over all ten
    /// patients (see `docs/benchmarks.md`): SR-5 / SR-10 0.791 / 0.903 with `false`, 0.802 /
    /// 0.910 with `true`; frames more than 5 mm off in the trachea within the first 120 frames
    /// of each patient 596 → 506.
    pub prior_at_prediction: bool,
    /// Rotation lever of the pose increment, mm ([`crate::increment`]; > 0). Default 30 (the
    /// chart's own [`crate::increment::DEFAULT_LEVER_MM`] is 10): one increment unit is then
    /// 1/30 rad ≈ 1.9°, so the motion prior (`alpha_motion`) charges a frame-to-frame turn of
    /// 15° — which the scope does not make, but a search sliding along the rotation–translation
    /// ambiguity of a tube does — as much as a 7.9 mm step. Measured with the motion prior at
    /// 1e-3: patient-01 SR-5 0.825 at 10, 0.801 at 20, 0.837 at 30; `bubbles-at-carina` 0.944 →
    /// 0.967, `mucus-on-lens` 0.893 → 0.897 (10 → 30).
    pub lever_mm: f64,
    /// Landmark distance charged for a detected branch that the candidate pose cannot see, in
    /// image diagonals (0..=2). Default 0.5.
    pub missing_landmark_penalty: f64,
    /// Cap on the centerline term (> 0): beyond it the prior no longer grows, so a wrong vote
    /// cannot dominate the image terms. Default 8 (`d = 2r`).
    pub centerline_cap: f64,
    /// Roll hypotheses tried per position on re-initialisation (1..=36). Default 8 (45° apart).
    pub reinit_rolls: usize,
    /// Positions along the voted branch, and along each unnamed trunk below it, tried on
    /// re-initialisation (1..=9), spread evenly around each one's middle (the paper uses the
    /// voted branch's middle alone: 1). Default 3 (at 25, 50, 75 %).
    pub reinit_positions: usize,
    /// Most distance between neighbouring re-initialisation positions along a branch, mm
    /// (≥ 0 and finite; 0 = off): a branch longer than `reinit_positions` spacings gets one
    /// position per spacing instead, each centred in an equal part of its whole length (at most
    /// 24). Default 10: a refinement does not reach far along a straight tube's axis, where
    /// relative depth hardly changes, and three positions along a 120-mm trachea lie 30 mm
    /// apart. Measured on suite `paper10`, pansv2 over all ten patients (see
    /// `docs/benchmarks.md`): SR-5 / SR-10 0.822 / 0.924 off, 0.827 / 0.928 at 10 mm;
    /// patients 01 and 02 alone 0.836 / 0.932 off, 0.853 / 0.950 at 10 mm, 0.851 / 0.949 at
    /// 20 mm.
    pub reinit_spacing_mm: f64,
    /// Landmark-aligned re-initialisation hypotheses (≥ 0 and finite; 0 = off): besides each
    /// facing hypothesis, the one turned so that this frame's detections point at their
    /// landmarks as seen from its position ([`crate::cost::align_to_landmarks`]); the value is
    /// the weight of the facing orientation in that fit, per unit of detection score: it holds
    /// the roll about a lone landmark, and about landmarks that lie close together in the view,
    /// and gives way where they lie apart. The scope looks about, so the truth is often 20–30°
    /// off the branch direction, too far for a refinement from a facing hypothesis. Default
    /// 0.1, measured on suite `paper10`, pansv2 over all ten patients (see
    /// `docs/benchmarks.md`): SR-5 / SR-10 0.862 / 0.940 off, 0.880 / 0.952 at 0.1, and
    /// 0.895 / 0.958 at 0.03, which missed suite `ci`'s onnx-depth bound (SR-5 0.840 against
    /// 0.85) where 0.1 holds every bound.
    pub reinit_align_prior: f64,
    /// Hypotheses (best by their starting cost) refined by Powell on re-initialisation
    /// (1..=`reinit_rolls · reinit_positions`). Default 2.
    pub reinit_refine: usize,
    /// Consecutive failed frames before re-initialising (1..=30): 1 re-initialises on the
    /// first failure, as the paper describes. Default 1.
    pub reinit_after_failures: usize,
    /// Frames of the voting window that must name the voted branch, the current frame among
    /// them, before re-initialising on it (1..=`vote_window`). The paper re-initialises "after
    /// the field of view recovers" and the detector recognises landmarks: a frame without
    /// detections, or one whose lone (false-alarm) detection names a far branch, is no such
    /// recovery. 1 = re-initialise whenever the current frame votes for the window's winner.
    /// Default 2: measured on suite `paper10`'s patient-01 (SR-5 0.740 with 1, 0.774 with 2,
    /// 0.722 with 3, before the motion prior; see `docs/benchmarks.md`).
    pub reinit_min_votes: usize,
    /// Weight of the motion prior of the frame-to-frame search (≥ 0 and finite; 0 = none):
    /// `alpha_motion · |x|²` is added to the cost Powell minimises, `x` the pose increment from
    /// the prior's centre (the constant-velocity prediction with `prior_at_prediction`, else
    /// the search's start; mm, and lever-mm for rotations). Along directions the cues do not
    /// observe (axial position in a straight tube, where relative depth looks the same at every
    /// depth; everything on a blind frame) the image terms are flat and noise would walk the
    /// estimate; the prior keeps it on the motion model there and is negligible where the image
    /// terms have a clear minimum. The reported cost and the τ test leave it out;
    /// re-initialisation searches do not use it.
    /// Default 1e-3 (a 3 mm step costs 0.009, a 10 mm one 0.1): measured on patient-01, SR-5
    /// 0.774 without, 0.794 at 3e-4, 0.825 at 1e-3, 0.818 at 3e-3, 0.810 at 1e-2.
    pub alpha_motion: f64,
}

impl Default for TrackerParams {
    fn default() -> Self {
        Self {
            alpha_depth: 1.0,
            alpha_landmarks: 2.0,
            alpha_centerline: 0.01,
            use_depth: true,
            use_landmarks: true,
            use_centerline: true,
            reinit: true,
            tau: 0.35,
            cost_width: 16,
            cost_height: 16,
            depth_cell_spread: 0.5,
            depth_cue_box: 0.25,
            vote_window: 5,
            min_landmark_score: 0.5,
            max_evaluations: 60,
            xtol: 1e-3,
            ftol: 2e-4,
            line_tol: 0.02,
            motion_model: true,
            prior_at_prediction: true,
            lever_mm: 30.0,
            missing_landmark_penalty: 0.5,
            centerline_cap: 8.0,
            reinit_rolls: 8,
            reinit_positions: 3,
            reinit_spacing_mm: 10.0,
            reinit_align_prior: 0.1,
            reinit_refine: 2,
            reinit_after_failures: 1,
            reinit_min_votes: 2,
            alpha_motion: 1e-3,
        }
    }
}

/// A [`TrackerParams`] field outside its range.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("invalid tracker parameter `{field}` = {value}: allowed {allowed}")]
pub struct TrackerParamError {
    /// The field of [`TrackerParams`].
    pub field: &'static str,
    /// The rejected value, as written.
    pub value: String,
    /// What is allowed.
    pub allowed: &'static str,
}

fn check(
    ok: bool,
    field: &'static str,
    value: impl ToString,
    allowed: &'static str,
) -> Result<(), TrackerParamError> {
    if ok {
        Ok(())
    } else {
        Err(TrackerParamError {
            field,
            value: value.to_string(),
            allowed,
        })
    }
}

fn weight(field: &'static str, value: f64) -> Result<(), TrackerParamError> {
    check(
        value.is_finite() && value >= 0.0,
        field,
        value,
        "a finite weight >= 0",
    )
}

impl TrackerParams {
    /// Checks every field against the range in its doc.
    pub fn validate(&self) -> Result<(), TrackerParamError> {
        weight("alpha_depth", self.alpha_depth)?;
        weight("alpha_landmarks", self.alpha_landmarks)?;
        weight("alpha_centerline", self.alpha_centerline)?;
        check(
            self.tau.is_finite() && self.tau > 0.0,
            "tau",
            self.tau,
            "a finite threshold > 0",
        )?;
        check(
            (1..=256).contains(&self.cost_width),
            "cost_width",
            self.cost_width,
            "1..=256 pixels",
        )?;
        check(
            (1..=256).contains(&self.cost_height),
            "cost_height",
            self.cost_height,
            "1..=256 pixels",
        )?;
        check(
            self.depth_cell_spread.is_finite() && self.depth_cell_spread >= 0.0,
            "depth_cell_spread",
            self.depth_cell_spread,
            "a finite value >= 0 (0 = plain NCC)",
        )?;
        check(
            self.depth_cue_box > 0.0 && self.depth_cue_box <= 1.0,
            "depth_cue_box",
            self.depth_cue_box,
            "a fraction of the cell's side in (0, 1] (1 = the whole cell)",
        )?;
        check(
            (1..=100).contains(&self.vote_window),
            "vote_window",
            self.vote_window,
            "1..=100 frames",
        )?;
        check(
            (0.0..=1.0).contains(&self.min_landmark_score),
            "min_landmark_score",
            self.min_landmark_score,
            "0..=1",
        )?;
        check(
            self.max_evaluations >= 10,
            "max_evaluations",
            self.max_evaluations,
            ">= 10 (one Powell sweep over 6 coordinates needs several per line search)",
        )?;
        check(
            self.xtol > 0.0 && self.xtol < 1.0,
            "xtol",
            self.xtol,
            "> 0 and < 1",
        )?;
        check(
            self.ftol > 0.0 && self.ftol < 1.0,
            "ftol",
            self.ftol,
            "> 0 and < 1",
        )?;
        check(
            self.line_tol.is_finite() && self.line_tol >= 0.0,
            "line_tol",
            self.line_tol,
            "a finite tolerance >= 0",
        )?;
        check(
            self.lever_mm.is_finite() && self.lever_mm > 0.0,
            "lever_mm",
            self.lever_mm,
            "a finite length > 0 mm",
        )?;
        check(
            (0.0..=2.0).contains(&self.missing_landmark_penalty),
            "missing_landmark_penalty",
            self.missing_landmark_penalty,
            "0..=2 image diagonals",
        )?;
        check(
            self.centerline_cap.is_finite() && self.centerline_cap > 0.0,
            "centerline_cap",
            self.centerline_cap,
            "a finite value > 0",
        )?;
        check(
            (1..=36).contains(&self.reinit_rolls),
            "reinit_rolls",
            self.reinit_rolls,
            "1..=36",
        )?;
        check(
            (1..=9).contains(&self.reinit_positions),
            "reinit_positions",
            self.reinit_positions,
            "1..=9",
        )?;
        check(
            self.reinit_spacing_mm.is_finite() && self.reinit_spacing_mm >= 0.0,
            "reinit_spacing_mm",
            self.reinit_spacing_mm,
            "a finite distance >= 0 mm (0 = off)",
        )?;
        check(
            self.reinit_align_prior.is_finite() && self.reinit_align_prior >= 0.0,
            "reinit_align_prior",
            self.reinit_align_prior,
            "a finite weight >= 0 (0 = no landmark-aligned hypotheses)",
        )?;
        check(
            self.reinit_refine >= 1
                && self.reinit_refine <= self.reinit_rolls * self.reinit_positions,
            "reinit_refine",
            self.reinit_refine,
            "1..=reinit_rolls·reinit_positions",
        )?;
        check(
            (1..=30).contains(&self.reinit_after_failures),
            "reinit_after_failures",
            self.reinit_after_failures,
            "1..=30",
        )?;
        weight("alpha_motion", self.alpha_motion)?;
        check(
            self.reinit_min_votes >= 1 && self.reinit_min_votes <= self.vote_window,
            "reinit_min_votes",
            self.reinit_min_votes,
            "1..=vote_window frames",
        )?;
        check(
            self.use_depth || self.use_landmarks || self.use_centerline,
            "use_depth",
            "false (with use_landmarks and use_centerline false)",
            "at least one of use_depth, use_landmarks, use_centerline true",
        )?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_round_trip_through_json() {
        let p = TrackerParams::default();
        p.validate().expect("defaults are valid");
        let text = serde_json::to_string(&p).expect("serialises");
        let back: TrackerParams = serde_json::from_str(&text).expect("parses");
        assert_eq!(back, p);
        let partial: TrackerParams = serde_json::from_str(r#"{"tau": 0.5}"#).expect("partial");
        assert_eq!(partial.tau, 0.5);
        assert_eq!(partial.cost_width, p.cost_width);
    }

    #[test]
    fn unknown_fields_and_out_of_range_values_are_named() {
        let err = serde_json::from_str::<TrackerParams>(r#"{"taux": 0.5}"#).expect_err("unknown");
        assert!(err.to_string().contains("taux"), "{err}");
        type Spoil = fn(&mut TrackerParams);
        let cases: [(&str, Spoil); 18] = [
            ("tau", |p| p.tau = f64::NAN),
            ("cost_width", |p| p.cost_width = 0),
            ("depth_cell_spread", |p| p.depth_cell_spread = -0.1),
            ("depth_cell_spread", |p| p.depth_cell_spread = f64::INFINITY),
            ("depth_cue_box", |p| p.depth_cue_box = 0.0),
            ("depth_cue_box", |p| p.depth_cue_box = 1.5),
            ("depth_cue_box", |p| p.depth_cue_box = f64::NAN),
            ("alpha_depth", |p| p.alpha_depth = -1.0),
            ("min_landmark_score", |p| p.min_landmark_score = 1.5),
            ("vote_window", |p| p.vote_window = 0),
            ("reinit_refine", |p| p.reinit_refine = 100),
            ("reinit_after_failures", |p| p.reinit_after_failures = 0),
            ("reinit_min_votes", |p| p.reinit_min_votes = 6),
            ("alpha_motion", |p| p.alpha_motion = f64::INFINITY),
            ("reinit_spacing_mm", |p| p.reinit_spacing_mm = -1.0),
            ("reinit_spacing_mm", |p| p.reinit_spacing_mm = f64::NAN),
            ("reinit_align_prior", |p| p.reinit_align_prior = -0.1),
            ("reinit_align_prior", |p| {
                p.reinit_align_prior = f64::INFINITY
            }),
        ];
        for (field, spoil) in cases {
            let mut p = TrackerParams::default();
            spoil(&mut p);
            let err = p.validate().expect_err(field);
            assert_eq!(err.field, field);
            assert!(err.to_string().contains(field), "{err}");
        }
        let none = TrackerParams {
            use_depth: false,
            use_landmarks: false,
            use_centerline: false,
            ..TrackerParams::default()
        };
        assert!(none.validate().is_err());
    }
}
