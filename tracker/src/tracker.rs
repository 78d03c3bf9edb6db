//! The per-frame PANSv2 tracker: Powell from the previous estimate, branch voting, failure
//! detection and automatic re-initialisation.
//!
//! Each [`Tracker::track`] call:
//! 1. resamples the frame's cues for the cost ([`CostModel::prepare`]); with no usable cue at
//!    all (cues `None`, a depth cue of holes and no usable detection) the frame is **failed**,
//!    the pose is held, and the tracker is marked lost;
//! 2. adds the frame's branch-level location to the voting window ([`crate::voting`]); the
//!    centerline term takes the best of the window winner's neighbourhood (the branch, its
//!    parent and children) and that of the branch nearest the previous estimate: the paper
//!    constrains to the voted branch only, but a vote lags a carina by a window and a false
//!    alarm can win a window of blind frames, and then the term drags a good estimate towards a
//!    branch it is not in (on `paper10` patient-06 PANSv2 scored below its own no-centerline
//!    ablation that way);
//! 3. minimises the cost with Powell over a pose increment around the previous estimate
//!    ([`crate::increment`]), at most `max_evaluations` evaluations, with the motion prior
//!    `alpha_motion · |x − c|²` added to the cost, `c` the constant-velocity prediction's
//!    translation (with `prior_at_prediction`; else the search's start), so that directions
//!    the cues do not observe stay on the motion model;
//! 4. when the final cost is above `tau` (the paper's failure test), or the tracker was lost,
//!    and the view has recovered — this frame's detections name the window's winner and at
//!    least `reinit_min_votes` frames of the window do — **re-initialises**: poses at
//!    `reinit_positions` points along the voted branch's centerline (the paper takes its centre
//!    only; a branch longer than `reinit_positions` spacings of `reinit_spacing_mm` gets one
//!    point per spacing, since a refinement does not reach far along a straight tube's axis)
//!    and along each unnamed trunk below it ([`TrackerMap::location_region`]: a camera in
//!    the stem shared by two segments sees only their landmarks, and is voted into the named
//!    branch above), facing along it, at `reinit_rolls` rolls each, and each of those turned
//!    so that the frame's detections point at their landmarks (`reinit_align_prior`,
//!    [`crate::cost::align_to_landmarks`]: the scope looks about, and the truth is often
//!    20–30° off the branch direction), are scored once; the `reinit_refine` best are refined
//!    by Powell;
//!    the lowest cost of all (the plain search included) wins if it passes the `tau` test, and
//!    `reinit` is reported when a hypothesis won;
//! 5. the frame is failed when the winning cost is above `tau`, and the tracker is then lost.
//!
//! The tracker sees only the [`TrackerMap`] (a loaded airway), the frame camera, the initial pose
//! and the cues.
//!
//! Figures (`cargo bench -p bronchosim-tracker --bench track`; 256×256 frames, perfect cues,
//! 60-frame flight trachea → RMB → RIB, one thread on the 2-vCPU AMD EPYC dev machine): with
//! the defaults (16×16 grid, 60 evaluations) 11.5–13.2 ms wall per frame median (p95 14–16 ms),
//! 61.7 evaluations per frame, SR-5 1.0: within the 20 ms target. See `docs/benchmarks.md` for
//! the grid/budget sweep and where the time goes.

use bronchosim::anatomy::BranchId;
use bronchosim::camera::{Camera, CameraError};
use bronchosim::pose::Pose;
use bronchosim::render::RenderError;

use crate::cost::{
    CostModel, CostTerms, PreparedCues, align_to_landmarks, centerline_branches, facing,
    union_centerline_branches,
};
use crate::cues::Cues;
use crate::increment::PoseIncrement;
use crate::map::TrackerMap;
use crate::params::{TrackerParamError, TrackerParams};
use crate::powell::{PowellOptions, minimize};
use crate::voting::{BranchVoter, locate};

/// Why a tracker or its map could not be built.
#[derive(Debug, thiserror::Error)]
pub enum TrackerError {
    /// A parameter is out of range.
    #[error(transparent)]
    Params(#[from] TrackerParamError),
    /// The frame camera (or its cost-grid scaling) is invalid.
    #[error(transparent)]
    Camera(#[from] CameraError),
    /// The render scene could not be built from the airway mesh.
    #[error(transparent)]
    Render(#[from] RenderError),
    /// The airway has no mesh triangles: the depth term has nothing to render.
    #[error("the airway mesh has no triangles: the tracker needs the lumen surface to render")]
    EmptyMesh,
    /// The initial pose has a non-finite component.
    #[error("initial pose is not finite: every rotation and translation component must be finite")]
    InitialPose,
}

/// Most re-initialisation positions along one centerline, however long: a bound on the work of
/// one re-initialisation.
const MAX_POSITIONS_PER_BRANCH: usize = 24;

/// What the tracker says about one frame.
#[derive(Clone, Debug)]
pub struct FrameEstimate {
    /// The estimated pose (held from the previous frame when the frame had no usable cue).
    pub world_from_camera: Pose,
    /// The final cost; `+∞` when no cost could be evaluated.
    pub cost: f64,
    /// Whether the frame failed: no usable cue, or a final cost above `tau`.
    pub failed: bool,
    /// Whether a re-initialisation hypothesis gave this frame's pose.
    pub reinit: bool,
    /// The branch-level location voted over the window, by name.
    pub branch_voted: Option<String>,
    /// Cost evaluations made for this frame.
    pub evaluations: usize,
    /// The unweighted terms at the final pose.
    pub terms: CostTerms,
}

/// The best pose a search found.
#[derive(Clone, Copy, Debug)]
struct Found {
    pose: Pose,
    cost: f64,
    terms: CostTerms,
}

/// A PANSv2 tracker over one map, for one frame camera.
#[derive(Clone, Debug)]
pub struct Tracker<'m> {
    map: &'m TrackerMap,
    params: TrackerParams,
    model: CostModel,
    estimate: Pose,
    voter: BranchVoter,
    lost: bool,
    /// Failed frames in a row up to the last one.
    failed_streak: usize,
    /// The estimate before `estimate`, when both came from successful frames in a row.
    before: Option<Pose>,
    branches: Vec<BranchId>,
}

impl<'m> Tracker<'m> {
    /// A tracker starting from `initial` (`world_from_camera` of the first frame), for frames
    /// of `frame_camera` (detections are in its pixels).
    pub fn new(
        map: &'m TrackerMap,
        frame_camera: &Camera,
        params: &TrackerParams,
        initial: Pose,
    ) -> Result<Self, TrackerError> {
        params.validate()?;
        if !(initial.rotation.is_finite() && initial.translation_mm.is_finite()) {
            return Err(TrackerError::InitialPose);
        }
        Ok(Self {
            map,
            params: params.clone(),
            model: CostModel::new(frame_camera, params)?,
            estimate: initial,
            voter: BranchVoter::new(params.vote_window),
            lost: false,
            failed_streak: 0,
            before: None,
            branches: Vec::new(),
        })
    }

    /// The current estimate.
    pub fn estimate(&self) -> Pose {
        self.estimate
    }

    /// Whether the last frame failed (the next good frame then tries re-initialisation).
    pub fn is_lost(&self) -> bool {
        self.lost
    }

    /// Replaces the estimate (e.g. a manual re-registration); the tracker is no longer lost.
    pub fn set_estimate(&mut self, world_from_camera: Pose) {
        self.estimate = world_from_camera;
        self.lost = false;
        self.failed_streak = 0;
        self.before = None;
    }

    /// The cost of `pose` for `cues`, with the centerline term around `branch` (none: no
    /// centerline term). For diagnostics and tests; changes no tracking state.
    pub fn cost_at(
        &mut self,
        cues: &Cues,
        pose: &Pose,
        branch: Option<BranchId>,
    ) -> (f64, CostTerms) {
        let prepared = self.model.prepare(self.map, &self.params, cues);
        let mut branches = Vec::new();
        if let Some(b) = branch.filter(|_| self.params.use_centerline) {
            centerline_branches(self.map, b, &mut branches);
        }
        self.model
            .evaluate(self.map, &self.params, &prepared, &branches, pose)
    }

    /// Tracks one frame (see the module docs). `None` cues (the cue source failed) give a failed
    /// frame with the pose held; the next frame goes on.
    pub fn track(&mut self, cues: Option<&Cues>) -> FrameEstimate {
        let evaluations_before = self.model.evaluations();
        let prepared = cues
            .map(|c| self.model.prepare(self.map, &self.params, c))
            .unwrap_or_default();
        let vote = if prepared.detection_count() > 0 {
            locate(self.map, prepared.detections())
        } else {
            None
        };
        self.voter.push(vote);
        let voted = self.voter.winner();
        let branch_voted = voted
            .and_then(|b| self.map.branch_name(b))
            .map(str::to_owned);
        let centerline_usable = self.params.use_centerline;
        if !(prepared.has_depth() || prepared.detection_count() > 0) {
            self.lost = true;
            self.failed_streak += 1;
            self.before = None;
            return FrameEstimate {
                world_from_camera: self.estimate,
                cost: f64::INFINITY,
                failed: true,
                reinit: false,
                branch_voted,
                evaluations: 0,
                terms: CostTerms::default(),
            };
        }
        // The centerline term takes the best of the voted branch's neighbourhood and the
        // estimate's own (see the module docs): a lagging or false vote cannot drag a good
        // estimate off its branch.
        self.branches.clear();
        if centerline_usable {
            let own = self.map.nearest_branch(self.estimate.translation_mm);
            let roots = [voted, own].into_iter().flatten();
            union_centerline_branches(self.map, roots, &mut self.branches);
        }
        let (start, prior_centre) = self.start(&prepared);
        let mut best = self.search(
            &prepared,
            &start,
            self.params.alpha_motion,
            prior_centre.as_ref(),
        );
        let mut reinit = false;
        if self.params.reinit
            && (self.lost || !(best.is_some_and(|b| b.cost <= self.params.tau)))
            && self.failed_streak + 1 >= self.params.reinit_after_failures
            && let Some(branch) = voted
            // The view has recovered: this frame's detections name the voted branch, and
            // enough frames of the window agree (a lone false alarm is no location).
            && vote.is_some_and(|v| v.branch == branch)
            && self.voter.support(branch) >= self.params.reinit_min_votes
            && let Some(found) = self.reinitialise(&prepared, branch)
            // A hypothesis that fails the τ test itself is no recovery: taking it would only
            // jump the estimate to wherever garbage cues (an occluded frame) fit least badly.
            && found.cost <= self.params.tau
            && best.is_none_or(|b| found.cost < b.cost)
        {
            best = Some(found);
            reinit = true;
        }
        let evaluations = self.model.evaluations() - evaluations_before;
        let Some(best) = best else {
            self.lost = true;
            self.failed_streak += 1;
            self.before = None;
            return FrameEstimate {
                world_from_camera: self.estimate,
                cost: f64::INFINITY,
                failed: true,
                reinit: false,
                branch_voted,
                evaluations,
                terms: CostTerms::default(),
            };
        };
        let failed = best.cost.is_nan() || best.cost > self.params.tau;
        self.lost = failed;
        self.failed_streak = if failed { self.failed_streak + 1 } else { 0 };
        self.before = (!failed && !reinit).then_some(self.estimate);
        self.estimate = best.pose;
        FrameEstimate {
            world_from_camera: best.pose,
            cost: best.cost,
            failed,
            reinit,
            branch_voted,
            evaluations,
            terms: best.terms,
        }
    }

    /// Where this frame's search starts — the previous estimate, or (with the motion model) the
    /// constant-velocity prediction when it costs less — and where its motion prior is centred
    /// when that is not the start: the prediction's position, with `prior_at_prediction`.
    ///
    /// Why the prior may sit where the search does not start: along a direction the cues barely
    /// observe (axial position in the long, straight trachea, seen only through the far carina's
    /// few cells of the depth grid and through landmark positions that err by a few per cent of
    /// the image for frames on end) the two start costs differ by noise, so about every other
    /// frame the search starts from the held pose; a prior centred there pulls that frame's step
    /// towards zero, the next prediction is shorter, and the estimate's speed ratchets down while
    /// the scope goes on (on `paper10` the estimate fell up to 30 mm behind in the trachea with a
    /// cost below τ). Centred on the prediction, the prior keeps the estimate moving where the
    /// cues are silent and still yields where they speak.
    fn start(&mut self, cues: &PreparedCues) -> (Pose, Option<Pose>) {
        let Some(before) = self.before.filter(|_| self.params.motion_model) else {
            return (self.estimate, None);
        };
        // The last motion in the camera frame, applied once more.
        let step = before.inverse().compose(&self.estimate);
        let predicted = self.estimate.compose(&step);
        let (map, params, branches) = (self.map, &self.params, &self.branches);
        let (held, _) = self
            .model
            .evaluate(map, params, cues, branches, &self.estimate);
        let (moved, _) = self.model.evaluate(map, params, cues, branches, &predicted);
        let centre = self.params.prior_at_prediction.then_some(predicted);
        if moved < held {
            (predicted, centre)
        } else {
            (self.estimate, centre)
        }
    }

    /// Powell from `start` on the cost plus the motion prior `alpha_motion · |x − c|²`, `c` the
    /// translation of `prior_centre` from `start` (no rotation; 0 when there is no centre); the
    /// candidate lowest by that sum, with its cost (prior left out). `None` when `start` cannot
    /// be charted.
    fn search(
        &mut self,
        cues: &PreparedCues,
        start: &Pose,
        alpha_motion: f64,
        prior_centre: Option<&Pose>,
    ) -> Option<Found> {
        let chart = PoseIncrement::new(start, self.params.lever_mm).ok()?;
        // Only the translation moves: rotations are what the cues observe best, and a turn
        // carried on at a bend overshoots it (the perfect-cue flight of the tests then erred
        // 5.1 mm entering the right main bronchus, against 2.7 mm with translation alone).
        let centre = prior_centre.map_or([0.0; 6], |c| {
            let x = chart.increment_to(c);
            [x[0], x[1], x[2], 0.0, 0.0, 0.0]
        });
        let options = PowellOptions {
            xtol: self.params.xtol,
            ftol: self.params.ftol,
            maxiter: None,
            maxfev: Some(self.params.max_evaluations),
            reevaluate_line_start: false,
            line_abs_tol: self.params.line_tol,
        };
        let (map, params, branches) = (self.map, &self.params, &self.branches);
        let model = &mut self.model;
        let mut best: Option<(f64, Found)> = None;
        let result = minimize(
            |x: &[f64; 6]| {
                let pose = chart.candidate(x);
                let (cost, terms) = model.evaluate(map, params, cues, branches, &pose);
                let prior: f64 = x.iter().zip(&centre).map(|(v, c)| (v - c) * (v - c)).sum();
                let total = cost + alpha_motion * prior;
                if best.is_none_or(|(t, _)| total < t) {
                    best = Some((total, Found { pose, cost, terms }));
                }
                // +1 turns scipy's relative stop rule into an absolute one (see `ftol`).
                total + 1.0
            },
            [0.0; 6],
            &options,
        );
        result.ok()?;
        best.map(|(_, b)| b).filter(|b| b.cost.is_finite())
    }

    /// How many re-initialisation positions a centerline of `length_mm` gets when it is longer
    /// than `reinit_positions` spacings of `reinit_spacing_mm`: one per spacing, each centred
    /// in an equal part of the whole length (at most [`MAX_POSITIONS_PER_BRANCH`]); `None`: the
    /// `reinit_positions` rule.
    fn spaced_positions(&self, length_mm: f32) -> Option<usize> {
        let spacing = self.params.reinit_spacing_mm;
        if spacing <= 0.0 {
            return None;
        }
        let n = (f64::from(length_mm) / spacing).ceil() as usize;
        (n > self.params.reinit_positions).then_some(n.min(MAX_POSITIONS_PER_BRANCH))
    }

    /// Re-initialisation hypotheses along `branch` and the unnamed trunks below it (see the
    /// module docs); the best refined one.
    fn reinitialise(&mut self, cues: &PreparedCues, branch: BranchId) -> Option<Found> {
        let map = self.map;
        let mut region = Vec::new();
        map.location_region(branch, &mut region);
        self.branches.clear();
        if self.params.use_centerline {
            union_centerline_branches(map, region.iter().copied(), &mut self.branches);
        }
        let (positions, rolls) = (self.params.reinit_positions, self.params.reinit_rolls);
        let align_prior = self.params.reinit_align_prior;
        let mut rays = Vec::new();
        let twins = if align_prior > 0.0 { 2 } else { 1 };
        let mut scored: Vec<(f64, usize, Pose)> =
            Vec::with_capacity(region.len() * positions * rolls * twins);
        for centerline in region.iter().filter_map(|&b| map.centerline(b)) {
            let spaced = self.spaced_positions(centerline.length_mm());
            for k in 0..spaced.unwrap_or(positions) {
                let fraction = match spaced {
                    Some(n) => (k as f32 + 0.5) / n as f32,
                    None if positions == 1 => 0.5,
                    None => 0.25 + 0.5 * k as f32 / (positions - 1) as f32,
                };
                let Some((eye_mm, tangent)) = centerline.at_fraction(fraction) else {
                    continue;
                };
                if align_prior > 0.0 {
                    self.model
                        .landmark_rays(map, cues, eye_mm, tangent, &mut rays);
                }
                for r in 0..rolls {
                    let roll_rad = std::f32::consts::TAU * r as f32 / rolls as f32;
                    let Some(pose) = facing(eye_mm, tangent, roll_rad) else {
                        continue;
                    };
                    let (cost, _) =
                        self.model
                            .evaluate(map, &self.params, cues, &self.branches, &pose);
                    scored.push((cost, scored.len(), pose));
                    // Its twin turned to the landmarks (see `reinit_align_prior`).
                    if align_prior > 0.0
                        && let Some(aligned) = align_to_landmarks(&pose, &rays, align_prior)
                    {
                        let (cost, _) =
                            self.model
                                .evaluate(map, &self.params, cues, &self.branches, &aligned);
                        scored.push((cost, scored.len(), aligned));
                    }
                }
            }
        }
        scored.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let mut best: Option<Found> = None;
        for &(_, _, pose) in scored.iter().take(self.params.reinit_refine) {
            if let Some(found) = self.search(cues, &pose, 0.0, None)
                && best.is_none_or(|b| found.cost < b.cost)
            {
                best = Some(found);
            }
        }
        best
    }
}

#[cfg(test)]
mod tests;
