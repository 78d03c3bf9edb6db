//! The PANSv2 cost of a candidate pose: `L = α1·L_depth + α2·L_landmark + α3·L_centerline`.
//!
//! - **Depth**, `1 − NCC(z, z̄(s))` (range 0..2): the candidate's view is rendered by the CPU
//!   fast path ([`DepthRenderer`]) at a small grid (`cost_width × cost_height`) and correlated
//!   with the depth cue resampled to the same grid. The cue is box-averaged over the central
//!   `depth_cue_box` of each grid cell's footprint (the same normalised image area; every cue
//!   pixel whose centre falls in that box counts, holes left out), so network noise averages
//!   away while the value stays the one nearest the ray the render casts through the cell's
//!   centre; a cell whose box holds no finite pixel takes its whole footprint's mean. A
//!   [`DepthKind::Disparity`] cue is compared with `1/z` of the render. Only cells that are valid in both (a finite cue
//!   value and a wall hit in the render) count; NCC is invariant to the unknown scale and shift
//!   of relative depth. When fewer than [`MIN_OVERLAP`] of the cue's valid cells overlap a hit
//!   (a candidate outside the lumen seeing nothing), or either side is flat, the term is 2 (the
//!   worst), so such candidates never win. The correlation is weighted: a cell whose cue
//!   varies inside it as much as `depth_cell_spread` times the spread of the cell means over
//!   the frame counts half (`1 / (1 + (s / (k · S))²)`), because its box mean and the one ray
//!   rendered through its centre disagree at every pose (the far lumen's edge). Spread 0 gives
//!   the paper's plain NCC.
//! - **Landmarks** (range 0..~1): the paper's score-weighted mean L2 distance between detected
//!   and expected positions, over detections with score ≥ `min_landmark_score` whose branch the
//!   map knows, in units of the frame's image diagonal so the weights do not depend on the
//!   resolution. The expected position is exactly [`bronchosim::labels::LandmarkSet::project`]'s
//!   (furthest visible centerline sample, wall occlusion tested), computed only for the detected
//!   branches, so the term is 0 at the true pose with perfect cues. A detected branch that the
//!   candidate cannot see costs `missing_landmark_penalty` diagonals.
//! - **Centerline** (range 0..`centerline_cap`): the paper's likelihood is the product of
//!   Gaussians `N(d; 0, σd²)·N(φ; 0, σφ²)` with `σd = r/2` and `σφ = π/6`, for the distance `d` of
//!   the camera centre from the voted branch's centerline and the angle `φ` between the optical
//!   axis and the branch direction there. The cost is its negative logarithm with the constant
//!   normalisers dropped: `d²/(2σd²) + φ²/(2σφ²)` — 0 on the axis, 0.5 at `d = r/2` or
//!   `φ = 30°` — capped at `centerline_cap` so that a wrong vote cannot outweigh the image
//!   terms. Chosen over `1 − product` because the log keeps a gradient far from the axis
//!   (`1 − product` saturates at 1 beyond about `d = r`) and adds to the other terms the way
//!   log-likelihoods add. Because votes lag by a few frames at a bifurcation and one-landmark
//!   frames can name a child of the camera's branch, the term takes the best of the voted
//!   branch, its parent and its children.
//!
//! A term switched off, or without a cue this frame (no usable depth, no usable detection, no
//! branch), is left out of the sum and reported as `None` in [`CostTerms`].
//!
//! Grid size, measured (`cargo bench -p bronchosim-tracker --bench track`, 256×256 frames,
//! perfect cues, one thread): see `docs/benchmarks.md` for the figures that set the default 16×16.

use bronchosim::anatomy::BranchId;
use bronchosim::camera::{Camera, Lens};
use bronchosim::pose::Pose;
use bronchosim::render::DepthRenderer;
use glam::{Vec2, Vec3};

use crate::cues::{Cues, DepthKind};
use crate::map::TrackerMap;
use crate::params::TrackerParams;
use crate::tracker::TrackerError;

/// Least fraction of the cue's valid grid cells that must overlap a rendered wall hit for the
/// depth term to be computed (otherwise it is 2, the worst).
pub const MIN_OVERLAP: f64 = 0.5;

/// Least fraction of the grid's cells that must hold a finite cue value for the depth cue to be
/// used at all: a cue that is mostly holes carries no shape.
pub const MIN_CUE_COVERAGE: f64 = 0.25;

/// How far beyond the lens's field of view a landmark point may lie from a re-initialisation
/// hypothesis's optical axis and still be aligned to ([`CostModel::landmark_rays`]): 30°, about
/// as far as the scope looks away from the branch direction.
pub const ALIGN_CONE_MARGIN_RAD: f64 = std::f64::consts::FRAC_PI_6;

/// σφ of the paper's centerline Gaussian: π/6.
const SIGMA_ANGLE_RAD: f64 = std::f64::consts::PI / 6.0;

/// The unweighted terms of one evaluation; `None` where the term is off or has no cue.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CostTerms {
    /// `1 − NCC`, 0..2.
    pub depth: Option<f64>,
    /// Score-weighted mean distance, image diagonals.
    pub landmarks: Option<f64>,
    /// Negative log of the centerline likelihood, capped.
    pub centerline: Option<f64>,
}

/// One usable detection: landmark index, score and frame pixel position.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Detection {
    landmark: usize,
    score: f64,
    uv: Vec2,
}

/// One frame's cues, resampled for the cost: the depth cue on the cost grid and the usable
/// detections. Built by [`CostModel::prepare`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PreparedCues {
    /// Cue on the cost grid, row-major; NaN where the cell had no finite cue value. Empty when
    /// there is no usable depth cue.
    grid: Vec<f32>,
    /// Each cell's weight in the depth correlation (`TrackerParams::depth_cell_spread`), the
    /// grid's length.
    weights: Vec<f64>,
    kind: Option<DepthKind>,
    valid_cells: usize,
    detections: Vec<Detection>,
}

impl PreparedCues {
    /// Whether a usable depth cue is present.
    pub fn has_depth(&self) -> bool {
        self.kind.is_some()
    }

    /// Number of usable detections (score ≥ minimum, branch known).
    pub fn detection_count(&self) -> usize {
        self.detections.len()
    }

    /// Landmark indices of the usable detections, with their scores.
    pub fn detections(&self) -> impl Iterator<Item = (usize, f64)> + '_ {
        self.detections.iter().map(|d| (d.landmark, d.score))
    }
}

/// The cost's machinery for one frame camera: the depth fast path at the cost grid and the
/// scratch buffers, so an evaluation allocates nothing.
#[derive(Clone, Debug)]
pub struct CostModel {
    frame_camera: Camera,
    frame_lens: Lens,
    diagonal_px: f64,
    renderer: DepthRenderer,
    depth_mm: Vec<f32>,
    /// Samples of one landmark that pass the cheap visibility tests: distance, index, pixel.
    order: Vec<(f32, usize, Vec2)>,
    /// Samples of one landmark within range and cone of [`Self::landmark_rays`]: distance, index.
    nearby: Vec<(f32, usize)>,
    /// How many evaluations have been made.
    evaluations: usize,
}

impl CostModel {
    /// A cost model for frames of `frame_camera`, rendering at `cost_width × cost_height`.
    pub fn new(frame_camera: &Camera, params: &TrackerParams) -> Result<Self, TrackerError> {
        frame_camera.validate()?;
        let grid_camera = frame_camera.scaled(params.cost_width, params.cost_height)?;
        let renderer = DepthRenderer::new(&grid_camera)?;
        let n = renderer.pixel_count();
        Ok(Self {
            frame_camera: frame_camera.clone(),
            frame_lens: frame_camera.lens(),
            diagonal_px: f64::from(frame_camera.width).hypot(f64::from(frame_camera.height)),
            renderer,
            depth_mm: vec![0.0; n],
            order: Vec::new(),
            nearby: Vec::new(),
            evaluations: 0,
        })
    }

    /// Evaluations made so far.
    pub fn evaluations(&self) -> usize {
        self.evaluations
    }

    /// Resamples a frame's cues for the cost (see the module docs). A depth cue whose size does
    /// not match its values, or that covers less than [`MIN_CUE_COVERAGE`] of the grid, is
    /// dropped; so are detections with a non-finite position or score, a score below the
    /// minimum, or a branch the map does not know, and repeats of a branch (the first is kept).
    pub fn prepare(&self, map: &TrackerMap, params: &TrackerParams, cues: &Cues) -> PreparedCues {
        let mut out = PreparedCues::default();
        if let Some(cue) = cues.depth.as_ref().filter(|_| params.use_depth) {
            let (gw, gh) = (params.cost_width as usize, params.cost_height as usize);
            let (cw, ch) = (cue.width as usize, cue.height as usize);
            if cw > 0 && ch > 0 && cue.values.len() == cw * ch {
                let mut sum = vec![0.0f64; gw * gh];
                let mut sum_sq = vec![0.0f64; gw * gh];
                let mut count = vec![0u32; gw * gh];
                let mut box_sum = vec![0.0f64; gw * gh];
                let mut box_count = vec![0u32; gw * gh];
                // Cell of a pixel centre, floor((p + 0.5) · cells / pixels), exact in integers,
                // and whether that centre lies in the cell's central box.
                let place = |p: usize, pixels: usize, cells: usize| {
                    let cell = ((2 * p + 1) * cells) / (2 * pixels);
                    let offset = (p as f64 + 0.5) * cells as f64 / pixels as f64 - cell as f64;
                    (cell, (offset - 0.5).abs() <= 0.5 * params.depth_cue_box)
                };
                let columns: Vec<(usize, bool)> = (0..cw).map(|i| place(i, cw, gw)).collect();
                for j in 0..ch {
                    let (gj, row_central) = place(j, ch, gh);
                    for (i, &(gi, column_central)) in columns.iter().enumerate() {
                        let v = cue.values[j * cw + i];
                        if v.is_finite() {
                            let k = gj * gw + gi;
                            sum[k] += f64::from(v);
                            sum_sq[k] += f64::from(v) * f64::from(v);
                            count[k] += 1;
                            if row_central && column_central {
                                box_sum[k] += f64::from(v);
                                box_count[k] += 1;
                            }
                        }
                    }
                }
                out.grid = (0..gw * gh)
                    .map(|k| {
                        if box_count[k] > 0 {
                            (box_sum[k] / f64::from(box_count[k])) as f32
                        } else if count[k] > 0 {
                            (sum[k] / f64::from(count[k])) as f32
                        } else {
                            f32::NAN
                        }
                    })
                    .collect();
                out.weights = cell_weights(&sum, &sum_sq, &count, params.depth_cell_spread);
                out.valid_cells = count.iter().filter(|&&c| c > 0).count();
                if out.valid_cells as f64 >= MIN_CUE_COVERAGE * (gw * gh) as f64 {
                    out.kind = Some(cue.kind);
                } else {
                    out.grid.clear();
                    out.weights.clear();
                    out.valid_cells = 0;
                }
            }
        }
        if params.use_landmarks {
            for det in &cues.landmarks {
                let usable = det.score.is_finite()
                    && det.score >= params.min_landmark_score
                    && det.score > 0.0
                    && det.u.is_finite()
                    && det.v.is_finite();
                let Some(landmark) = map.landmark_index(&det.branch).filter(|_| usable) else {
                    continue;
                };
                if out.detections.iter().any(|d| d.landmark == landmark) {
                    continue;
                }
                out.detections.push(Detection {
                    landmark,
                    score: f64::from(det.score),
                    uv: Vec2::new(det.u, det.v),
                });
            }
        }
        out
    }

    /// The cost of `pose` and its terms. `branches` are the branches whose centerlines the
    /// centerline term may use (empty: no centerline term). Never NaN: a pose that cannot be
    /// scored costs `+∞`.
    pub fn evaluate(
        &mut self,
        map: &TrackerMap,
        params: &TrackerParams,
        cues: &PreparedCues,
        branches: &[BranchId],
        pose: &Pose,
    ) -> (f64, CostTerms) {
        self.evaluations += 1;
        if !(pose.translation_mm.is_finite() && pose.rotation.is_finite()) {
            return (f64::INFINITY, CostTerms::default());
        }
        let mut terms = CostTerms::default();
        if let Some(kind) = cues.kind {
            terms.depth = Some(self.depth_term(map, cues, kind, pose));
        }
        if !cues.detections.is_empty() {
            terms.landmarks = Some(self.landmark_term(map, params, cues, pose));
        }
        if params.use_centerline && !branches.is_empty() {
            terms.centerline = centerline_term(map, params, branches, pose);
        }
        let total = params.alpha_depth * terms.depth.unwrap_or(0.0)
            + params.alpha_landmarks * terms.landmarks.unwrap_or(0.0)
            + params.alpha_centerline * terms.centerline.unwrap_or(0.0);
        (if total.is_nan() { f64::INFINITY } else { total }, terms)
    }

    fn depth_term(
        &mut self,
        map: &TrackerMap,
        cues: &PreparedCues,
        kind: DepthKind,
        pose: &Pose,
    ) -> f64 {
        if self
            .renderer
            .render(map.scene(), pose, &mut self.depth_mm, None)
            .is_err()
        {
            return 2.0;
        }
        // Weighted sums; with every weight 1 (`depth_cell_spread` 0) they are the plain ones.
        let mut n = 0usize;
        let (mut sw, mut sc, mut sr, mut scc, mut srr, mut scr) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        for ((&c, &z), &w) in cues.grid.iter().zip(&self.depth_mm).zip(&cues.weights) {
            if !(c.is_finite() && z > 0.0) {
                continue;
            }
            let c = f64::from(c);
            let r = match kind {
                DepthKind::Relative => f64::from(z),
                DepthKind::Disparity => 1.0 / f64::from(z),
            };
            n += 1;
            sw += w;
            sc += w * c;
            sr += w * r;
            scc += w * c * c;
            srr += w * r * r;
            scr += w * c * r;
        }
        if (n as f64) < MIN_OVERLAP * cues.valid_cells as f64 || n < 2 || sw <= 0.0 {
            return 2.0;
        }
        let nf = sw;
        let cov = scr - sc * sr / nf;
        let var_c = scc - sc * sc / nf;
        let var_r = srr - sr * sr / nf;
        if !(var_c > 0.0 && var_r > 0.0) {
            return 2.0;
        }
        let ncc = (cov / (var_c.sqrt() * var_r.sqrt())).clamp(-1.0, 1.0);
        if ncc.is_finite() { 1.0 - ncc } else { 2.0 }
    }

    fn landmark_term(
        &mut self,
        map: &TrackerMap,
        params: &TrackerParams,
        cues: &PreparedCues,
        pose: &Pose,
    ) -> f64 {
        let camera_from_world = pose.inverse();
        let (mut weighted, mut weights) = (0.0, 0.0);
        for det in &cues.detections {
            let error = match self.project(map, det.landmark, pose, &camera_from_world) {
                Some(uv) => f64::from(uv.distance(det.uv)) / self.diagonal_px,
                None => params.missing_landmark_penalty,
            };
            weighted += det.score * error;
            weights += det.score;
        }
        if weights > 0.0 {
            weighted / weights
        } else {
            0.0
        }
    }

    /// The detections as ray pairs for [`align_to_landmarks`], seen from `eye_mm`: each
    /// detection's viewing ray in the camera frame (its pixel unprojected by the frame camera)
    /// and the world direction from the eye to the landmark's furthest centerline sample within
    /// the far plane that the wall does not hide and that lies within [`ALIGN_CONE_MARGIN_RAD`]
    /// beyond the lens's field of view around the optical axis `forward` (world frame), with the
    /// detection's score. A roll about the axis does not change them, so the hypotheses of one
    /// position share them.
    /// That is the point the landmark term projects, with the field-of-view test widened because
    /// the orientation is what the rays are for (without any, the point is often behind the
    /// camera: the far end of the camera's own branch). Detections whose pixel does not
    /// unproject or whose landmark has no such sample are left out; `out` is cleared first.
    pub fn landmark_rays(
        &mut self,
        map: &TrackerMap,
        cues: &PreparedCues,
        eye_mm: Vec3,
        forward: Vec3,
        out: &mut Vec<LandmarkRay>,
    ) {
        out.clear();
        let forward = forward.normalize_or_zero();
        let cone_rad =
            (self.frame_lens.max_off_axis_rad() + ALIGN_CONE_MARGIN_RAD).min(std::f64::consts::PI);
        let min_cos = cone_rad.cos() as f32;
        let far = self.frame_camera.far_mm as f32;
        let bvh = &map.scene().bvh;
        for det in &cues.detections {
            let Some(camera) = self
                .frame_lens
                .unproject(det.uv)
                .and_then(|d| d.try_normalize())
            else {
                continue;
            };
            let Some(lm) = map.landmarks().landmarks.get(det.landmark) else {
                continue;
            };
            // Furthest first, as the landmark term orders them (ties by sample index); the
            // first that the wall does not hide.
            self.nearby.clear();
            for (i, &p) in lm.samples_mm.iter().enumerate() {
                let distance_mm = p.distance(eye_mm);
                if distance_mm > far || distance_mm <= 0.0 {
                    continue;
                }
                if ((p - eye_mm) / distance_mm).dot(forward) >= min_cos {
                    self.nearby.push((distance_mm, i));
                }
            }
            self.nearby
                .sort_unstable_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
            let best = self.nearby.iter().find_map(|&(distance_mm, i)| {
                let dir = (lm.samples_mm[i] - eye_mm) / distance_mm;
                (!bvh.occluded(eye_mm, dir, distance_mm * (1.0 - 1e-4)))
                    .then_some((distance_mm, dir))
            });
            if let Some((_, world)) = best {
                out.push(LandmarkRay {
                    camera,
                    world,
                    score: det.score,
                });
            }
        }
    }

    /// Where landmark `index` projects from `pose`: the same rule and result as
    /// [`bronchosim::labels::LandmarkSet::project`] (the furthest sample, ties by sample index,
    /// that passes range, near plane, lens validity, image bounds and wall occlusion), for one
    /// landmark and reusing the buffer. Cheaper in the same result: the cheap tests run on every
    /// sample first, so that only the samples that pass them are sorted (a search's candidates
    /// see a few of a branch's samples; sorting all of them dominated the term) and ray-tested
    /// for occlusion, furthest first, stopping at the first visible one.
    fn project(
        &mut self,
        map: &TrackerMap,
        index: usize,
        pose: &Pose,
        camera_from_world: &Pose,
    ) -> Option<Vec2> {
        let lm = map.landmarks().landmarks.get(index)?;
        let camera = &self.frame_camera;
        let (near, far) = (camera.near_mm as f32, camera.far_mm as f32);
        let eye = pose.translation_mm;
        self.order.clear();
        for (i, &p_world) in lm.samples_mm.iter().enumerate() {
            let distance_mm = p_world.distance(eye);
            if distance_mm > far {
                continue;
            }
            let p_camera = camera_from_world.transform_point(p_world);
            if p_camera.z < near {
                continue;
            }
            let Some(uv) = self.frame_lens.project(p_camera) else {
                continue;
            };
            if !Lens::in_image(uv, camera.width, camera.height) {
                continue;
            }
            self.order.push((distance_mm, i, uv));
        }
        // Furthest first; ties broken by sample index, as `LandmarkSet::project` orders them.
        self.order
            .sort_unstable_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        let bvh = &map.scene().bvh;
        for &(distance_mm, i, uv) in &self.order {
            let dir = (lm.samples_mm[i] - eye) / distance_mm.max(f32::MIN_POSITIVE);
            if bvh.occluded(eye, dir, distance_mm * (1.0 - 1e-4)) {
                continue;
            }
            return Some(uv);
        }
        None
    }
}

/// Each grid cell's weight in the depth correlation from the cue's per-cell sums (`sum`,
/// `sum_sq` over `count` pixels): `1 / (1 + (s / (spread · S))²)`, `s` the cue's standard
/// deviation inside the cell and `S` that of the valid cells' means; 1 everywhere when `spread`
/// is 0 or the means do not vary. Cells without a pixel get 1 (they are skipped anyway).
fn cell_weights(sum: &[f64], sum_sq: &[f64], count: &[u32], spread: f64) -> Vec<f64> {
    let means: Vec<Option<f64>> = sum
        .iter()
        .zip(count)
        .map(|(&s, &c)| (c > 0).then(|| s / f64::from(c)))
        .collect();
    let valid = || means.iter().flatten();
    let n = (valid().count() as f64).max(1.0);
    let frame_mean = valid().sum::<f64>() / n;
    let frame_sd = (valid().map(|m| (m - frame_mean).powi(2)).sum::<f64>() / n).sqrt();
    let weigh = spread > 0.0 && frame_sd > 0.0;
    means
        .iter()
        .zip(sum_sq)
        .zip(count)
        .map(|((mean, &sq), &c)| match mean {
            Some(m) if weigh => {
                let relative_sd = (sq / f64::from(c) - m * m).max(0.0).sqrt() / frame_sd;
                1.0 / (1.0 + (relative_sd / spread).powi(2))
            }
            _ => 1.0,
        })
        .collect()
}

/// The centerline term for `pose` over the candidate `branches` (the best of them), `None`
/// when none has a segment.
fn centerline_term(
    map: &TrackerMap,
    params: &TrackerParams,
    branches: &[BranchId],
    pose: &Pose,
) -> Option<f64> {
    let forward = pose.forward();
    let mut best: Option<f64> = None;
    for &id in branches {
        let Some(hit) = map
            .centerline(id)
            .and_then(|c| c.nearest(pose.translation_mm))
        else {
            continue;
        };
        let sigma_d = f64::from(hit.radius_mm.max(0.05)) / 2.0;
        let d = f64::from(hit.distance_mm);
        let cos = f64::from(forward.dot(hit.tangent)).clamp(-1.0, 1.0);
        let angle = cos.acos();
        let cost = (d * d / (2.0 * sigma_d * sigma_d)
            + angle * angle / (2.0 * SIGMA_ANGLE_RAD * SIGMA_ANGLE_RAD))
            .min(params.centerline_cap);
        if best.is_none_or(|b| cost < b) {
            best = Some(cost);
        }
    }
    best
}

/// The branches the centerline term considers around `branch`: itself, its parent and its
/// children (see the module docs for why).
pub fn centerline_branches(map: &TrackerMap, branch: BranchId, out: &mut Vec<BranchId>) {
    out.clear();
    let Some(b) = map.tree().branch(branch) else {
        return;
    };
    out.push(branch);
    out.extend(b.parent);
    out.extend(b.children.iter().copied());
}

/// The union of [`centerline_branches`] over `roots`, each branch once, in first-seen order,
/// into `out`: the term's set when it looks around several branches at once.
pub fn union_centerline_branches(
    map: &TrackerMap,
    roots: impl IntoIterator<Item = BranchId>,
    out: &mut Vec<BranchId>,
) {
    out.clear();
    for root in roots {
        let Some(b) = map.tree().branch(root) else {
            continue;
        };
        let around = std::iter::once(root)
            .chain(b.parent)
            .chain(b.children.iter().copied());
        for id in around {
            if !out.contains(&id) {
                out.push(id);
            }
        }
    }
}

/// One detection as a pair of unit rays: where the camera sees it (camera frame) and where its
/// landmark lies from a hypothesised eye (world frame). Built by [`CostModel::landmark_rays`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LandmarkRay {
    /// Viewing ray of the detected pixel, camera frame, unit length.
    pub camera: Vec3,
    /// Direction from the eye to the landmark's point, world frame, unit length.
    pub world: Vec3,
    /// The detection's score, its weight in the fit.
    pub score: f64,
}

/// The camera orientation at `pose`'s position that best turns the detections' viewing rays
/// onto their landmarks' directions, kept near `pose`'s own where the rays leave it free:
/// the rotation `R` minimising `Σ sᵢ·|R·cᵢ − wᵢ|² + λ·Σₖ |R·eₖ − R₀·eₖ|²` (Wahba's problem, solved
/// by the SVD of `Σ sᵢ·wᵢ·cᵢᵀ + λ·R₀`), with `λ = prior_weight · Σ sᵢ` and `R₀` `pose`'s rotation.
/// As `prior_weight` goes to 0, one detection fixes two of the three angles and the prior the
/// roll about it, and two or more fix all three; at a finite weight the result gives way to
/// `R₀` most along what the rays observe least (the roll about landmarks close together in the
/// view). `None` without rays.
///
/// Re-initialisation places its hypotheses facing down a centerline, but the scope looks about
/// (the truth is often 20–30° off the branch direction): facing hypotheses then start too far
/// for a refinement, while the landmarks the vote came from say where the camera points.
pub fn align_to_landmarks(pose: &Pose, rays: &[LandmarkRay], prior_weight: f64) -> Option<Pose> {
    use nalgebra::{Matrix3, Vector3};
    if rays.is_empty() {
        return None;
    }
    let total: f64 = rays.iter().map(|r| r.score).sum();
    let r0 = glam::DMat3::from_quat(pose.rotation.as_dquat());
    // glam and nalgebra both store matrices column by column.
    let mut h = Matrix3::from_column_slice(&r0.to_cols_array()) * (prior_weight * total);
    for r in rays {
        let w = Vector3::from(r.world.as_dvec3().to_array()) * r.score;
        h += w * Vector3::from(r.camera.as_dvec3().to_array()).transpose();
    }
    let svd = h.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let d = (u * v_t).determinant().signum();
    let r = u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * v_t;
    let q = glam::DQuat::from_mat3(&glam::DMat3::from_cols_slice(r.as_slice()))
        .normalize()
        .as_quat()
        .normalize();
    q.is_finite().then(|| Pose::new(q, pose.translation_mm))
}

/// Unit vector helper for tests and re-initialisation: the camera pose at `eye_mm` facing along
/// `forward`, rolled by `roll_rad` about the optical axis from the "down = posterior" frame.
pub fn facing(eye_mm: Vec3, forward: Vec3, roll_rad: f32) -> Option<Pose> {
    let reference = if forward.normalize_or_zero().dot(Vec3::Y).abs() > 0.9 {
        Vec3::Z
    } else {
        Vec3::Y
    };
    let base = Pose::looking(eye_mm, forward, reference)?;
    let roll = glam::Quat::from_rotation_z(roll_rad);
    Some(Pose::new(base.rotation * roll, eye_mm))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cues::DepthCue;
    use crate::testkit::{flight, map, perfect_cues};

    #[test]
    fn a_cell_that_varies_like_the_frame_counts_half() {
        // Three cells: uniform at 10, uniform at 30, and pixels 0 and 40 (mean 20, sd 20).
        // The means 10, 30, 20 have a standard deviation of sqrt(200/3).
        let sum = [20.0, 60.0, 40.0];
        let sum_sq = [200.0, 1800.0, 1600.0];
        let count = [2, 2, 2];
        let frame_sd = (200.0f64 / 3.0).sqrt();
        let spread = 20.0 / frame_sd;
        let w = cell_weights(&sum, &sum_sq, &count, spread);
        assert_eq!(w[0], 1.0);
        assert_eq!(w[1], 1.0);
        assert!((w[2] - 0.5).abs() < 1e-12, "{w:?}");
        // Twice the spread: (1/2)² → 1/(1 + 1/4).
        let w = cell_weights(&sum, &sum_sq, &count, 2.0 * spread);
        assert!((w[2] - 0.8).abs() < 1e-12, "{w:?}");
        // Off, and an empty cell.
        assert_eq!(cell_weights(&sum, &sum_sq, &count, 0.0), vec![1.0; 3]);
        assert_eq!(cell_weights(&[0.0], &[0.0], &[0], 1.0), vec![1.0]);
    }

    #[test]
    fn a_cell_takes_the_cue_of_its_central_box_or_its_whole_mean_when_the_box_is_empty() {
        // A 32 × 32 cue on a 2 × 2 grid: 16 × 16 pixels a cell. 100 on the 4 × 4 pixels at
        // each cell's centre (6..=9 and 22..=25 in both axes), 0 elsewhere.
        let camera = Camera::default_bronchoscope();
        let central = |p: u32| (6..=9).contains(&(p % 16));
        let values = (0..32 * 32)
            .map(|k| {
                if central(k % 32) && central(k / 32) {
                    100.0
                } else {
                    0.0
                }
            })
            .collect();
        let cue = |width, height, values| Cues {
            depth: Some(DepthCue {
                width,
                height,
                values,
                kind: DepthKind::Relative,
            }),
            landmarks: Vec::new(),
        };
        let grid_of = |cue_box: f64, cues: &Cues| {
            let params = TrackerParams {
                cost_width: 2,
                cost_height: 2,
                depth_cue_box: cue_box,
                ..TrackerParams::default()
            };
            let model = CostModel::new(&camera, &params).expect("valid camera");
            model.prepare(map(), &params, cues).grid
        };
        let fine = cue(32, 32, values);
        assert_eq!(grid_of(0.25, &fine), vec![100.0; 4]);
        // The whole cell: 16 of 256 pixels at 100.
        assert_eq!(grid_of(1.0, &fine), vec![6.25; 4]);
        // A 4 × 4 cue has 2 × 2 pixels a cell, their centres a quarter of the cell from its
        // centre, outside a 0.25 box: each cell falls back to the mean of its four.
        let coarse = cue(4, 4, (0..16).map(|k| k as f32).collect());
        assert_eq!(grid_of(0.25, &coarse), vec![2.5, 4.5, 10.5, 12.5]);
        assert_eq!(grid_of(0.5, &coarse), vec![2.5, 4.5, 10.5, 12.5]);
    }

    #[test]
    fn spread_zero_is_the_plain_ncc_and_weighting_keeps_the_truth_cheapest() {
        let camera = Camera::default_bronchoscope();
        let poses = flight(12, 1.5, 0.0);
        let truth = poses[6];
        let cues = perfect_cues(&camera, &truth);
        let plain_params = TrackerParams {
            depth_cell_spread: 0.0,
            ..TrackerParams::default()
        };
        let weighted_params = TrackerParams::default();
        assert!(weighted_params.depth_cell_spread > 0.0);
        for params in [&plain_params, &weighted_params] {
            let mut model = CostModel::new(&camera, params).expect("valid camera");
            let prepared = model.prepare(map(), params, &cues);
            let at_truth = model.depth_term(map(), &prepared, DepthKind::Relative, &truth);
            for other in [poses[3], poses[9]] {
                let off = model.depth_term(map(), &prepared, DepthKind::Relative, &other);
                assert!(at_truth < off, "{at_truth} against {off}");
            }
        }
        // The plain correlation, written out, equals the term with every weight 1.
        let mut model = CostModel::new(&camera, &plain_params).expect("valid camera");
        let prepared = model.prepare(map(), &plain_params, &cues);
        assert!(prepared.weights.iter().all(|&w| w == 1.0));
        let term = model.depth_term(map(), &prepared, DepthKind::Relative, &poses[4]);
        let (c, r): (Vec<f64>, Vec<f64>) = prepared
            .grid
            .iter()
            .zip(&model.depth_mm)
            .filter(|(c, z)| c.is_finite() && **z > 0.0)
            .map(|(&c, &z)| (f64::from(c), f64::from(z)))
            .unzip();
        let n = c.len() as f64;
        let (mc, mr) = (c.iter().sum::<f64>() / n, r.iter().sum::<f64>() / n);
        let cov: f64 = c.iter().zip(&r).map(|(a, b)| (a - mc) * (b - mr)).sum();
        let vc: f64 = c.iter().map(|a| (a - mc).powi(2)).sum();
        let vr: f64 = r.iter().map(|b| (b - mr).powi(2)).sum();
        let expected = 1.0 - cov / (vc * vr).sqrt();
        assert!((term - expected).abs() < 1e-9, "{term} against {expected}");
    }

    /// Rays seen from `truth` towards world directions `worlds`: what a perfect detector gives.
    fn rays_from(truth: &Pose, worlds: &[Vec3]) -> Vec<LandmarkRay> {
        worlds
            .iter()
            .map(|w| {
                let world = w.normalize();
                LandmarkRay {
                    camera: truth.rotation.inverse() * world,
                    world,
                    score: 1.0,
                }
            })
            .collect()
    }

    #[test]
    fn two_landmarks_fix_the_orientation_and_one_leaves_the_least_turn() {
        let eye = Vec3::new(3.0, -2.0, 40.0);
        let truth = facing(eye, Vec3::new(0.3, 0.2, 1.0), 0.7).expect("pose");
        // A facing hypothesis 30° off and rolled away.
        let start = facing(eye, Vec3::new(-0.2, -0.1, 1.0), 2.0).expect("pose");
        let angle = |a: &Pose, b: &Pose| a.rotation.angle_between(b.rotation).to_degrees();
        assert!(angle(&start, &truth) > 30.0);

        // Two landmarks fix all three angles: exactly without the prior, and within a few
        // degrees with the default one when they lie well apart in the view. (Close together
        // they leave the roll about them loose, and the prior then holds it near the start's.)
        let close = rays_from(
            &truth,
            &[Vec3::new(0.5, 0.1, 1.0), Vec3::new(0.0, 0.6, 1.0)],
        );
        let exact = align_to_landmarks(&start, &close, 1e-9).expect("aligned");
        assert_eq!(exact.translation_mm, eye);
        assert!(angle(&exact, &truth) < 0.05, "{}°", angle(&exact, &truth));
        let apart = rays_from(
            &truth,
            &[Vec3::new(0.9, 0.1, 1.0), Vec3::new(-0.7, 0.6, 1.0)],
        );
        let aligned = align_to_landmarks(&start, &apart, 0.03).expect("aligned");
        assert!(
            angle(&aligned, &truth) < 10.0,
            "{}°",
            angle(&aligned, &truth)
        );
        let loose = align_to_landmarks(&start, &close, 0.03).expect("aligned");
        assert!(angle(&loose, &truth) < angle(&start, &truth));

        // One landmark: its ray is turned onto it (exactly as the prior's weight goes to 0),
        // and the roll about it stays near the start's, so the turn from the start is no larger
        // than the truth's.
        let one = rays_from(&truth, &[Vec3::new(0.5, 0.1, 1.0)]);
        for (prior, within_deg) in [(0.03, 3.0), (1e-3, 0.1)] {
            let aligned = align_to_landmarks(&start, &one, prior).expect("aligned");
            let seen = aligned.rotation * one[0].camera;
            let off = seen.angle_between(one[0].world).to_degrees();
            assert!(off < within_deg, "prior {prior}: {off}°");
            assert!(angle(&aligned, &start) <= angle(&truth, &start));
        }
        // A heavy prior keeps the start.
        let kept = align_to_landmarks(&start, &one, 1e6).expect("aligned");
        assert!(angle(&kept, &start) < 0.01);

        assert_eq!(align_to_landmarks(&start, &[], 0.03), None);
    }

    #[test]
    fn landmark_rays_at_the_truth_point_where_the_camera_sees_the_landmarks() {
        // With perfect cues, a ray's camera vector turned by the true rotation points at the
        // landmark point found from the true eye (the furthest visible sample: the one the
        // labels project when it is in view).
        let camera = Camera::default_bronchoscope()
            .scaled(64, 64)
            .expect("camera");
        let params = TrackerParams::default();
        let mut model = CostModel::new(&camera, &params).expect("model");
        let (mut checked, mut exact) = (0, 0);
        for truth in flight(30, 2.0, 30.0).iter().step_by(6) {
            let cues = model.prepare(map(), &params, &perfect_cues(&camera, truth));
            let mut rays = Vec::new();
            let forward = truth.rotation * Vec3::Z;
            model.landmark_rays(map(), &cues, truth.translation_mm, forward, &mut rays);
            assert!(rays.len() <= cues.detection_count());
            for r in &rays {
                assert!((r.camera.length() - 1.0).abs() < 1e-5);
                assert!((r.world.length() - 1.0).abs() < 1e-5);
                let angle = (truth.rotation * r.camera)
                    .angle_between(r.world)
                    .to_degrees();
                // The widened cone may reach a further sample just outside the image.
                assert!(angle < 30.0, "{angle}°");
                exact += usize::from(angle < 0.5);
                checked += 1;
            }
        }
        assert!(
            exact * 5 >= checked * 4,
            "{exact} of {checked} rays at the projected point"
        );
        assert!(checked >= 20, "{checked} rays checked");
    }
}
