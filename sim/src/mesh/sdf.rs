//! The lumen field: a signed, distance-like function of position that is negative in the air of
//! the airway and positive in its wall. The mesh is its zero set.
//!
//! Construction, from the inside out:
//! 1. Every centerline segment is a rounded cone (a capsule whose radius is interpolated linearly
//!    between its two end radii); its distance is `|p - c(t)| - r(t)` with `c(t)` the projection
//!    of `p` on the segment. A branch is the hard minimum over its own segments, so a gently
//!    curved polyline gives an even tube with no bulge at its joints.
//! 2. In the trachea and main bronchi (Weibel generations 0 and 1) each segment is flattened on
//!    its posterior side (+y in LPS, projected perpendicular to the segment) by a smooth maximum
//!    with a plane — the membranous wall — and C-shaped cartilage ridges are added: raised-cosine
//!    bumps along the centerline on the anterior and lateral two thirds of the circumference.
//! 3. At each bifurcation (a parent with its children) the branch distances are joined by a
//!    polynomial smooth minimum whose blend radius is `blend_fraction` × the smallest radius
//!    meeting there, so the carina is rounded and there are no cracks. Branches that do not meet
//!    are joined by a hard minimum: two neighbouring but unrelated airways never grow a bridge.
//! 4. A low-amplitude mucosal undulation (one octave of OpenSimplex noise, seeded from
//!    `seed::stream(tree.seed, "mesh.noise", 0)`, clamped to ±1) is added last.
//!
//! Every modulation only pushes the wall inwards by a small fraction of the radius, so each
//! centerline point stays at least 0.6 × its radius from the wall (flattening ≤ 0.25, rings and
//! undulation capped at 10 % of the radius each).
//!
//! Evaluating every segment at every point would cost O(segments) per point; the field is
//! instead bucketed in a uniform spatial hash of cubic cells of [`CELL`] grid steps, each holding
//! the segments that can influence any point inside it (with margins derived from the blend
//! radii and modulation bounds, so the result is exact wherever it matters). A grid point always
//! uses the cell that contains it, so its value does not depend on who asks.

use std::f32::consts::PI;

use glam::Vec3;
use noise::{NoiseFn, OpenSimplex};
use rand::Rng;
use rayon::prelude::*;

use super::{MeshError, MeshParams};
use crate::anatomy::AirwayTree;
use crate::seed;

/// Grid steps (voxels) per edge of a hash cell. Small cells keep the segment lists short (a
/// segment is listed where it can matter anywhere in the cell, so the list grows with the cell's
/// diagonal); the extractor's bricks span several cells.
pub(crate) const CELL: i32 = 4;

/// C-ring coverage: the ring fades out between these values of the posterior cosine
/// `u = (p - c)·posterior / r`; the mid value 0.475 ≈ cos 62° leaves the posterior ≈ 1/3 bare.
const RING_U0: f32 = 0.35;
const RING_U1: f32 = 0.6;
/// Largest slope of `1 - smoothstep(RING_U0, RING_U1, u)` with respect to `u`.
const RING_SLOPE_U: f32 = 1.5 / (RING_U1 - RING_U0);

/// Largest cartilage ring depth and undulation amplitude as fractions of the radius.
const MAX_MODULATION_FRACTION: f32 = 0.1;

/// Largest supported coordinate magnitude, mm (keeps cell keys in 21 bits per axis).
const MAX_COORD_MM: f32 = 1.0e5;

/// One rounded-cone segment of a branch centerline, with everything its distance needs.
#[derive(Clone, Debug)]
struct Segment {
    start: Vec3,
    /// Unit direction from start to end (an arbitrary unit vector for a zero-length segment).
    axis: Vec3,
    len: f32,
    /// `1 / len`, or 0 for a zero-length segment (then every point projects onto the start).
    inv_len: f32,
    r0: f32,
    dr: f32,
    branch: u32,
    /// Arc length of the branch centerline at `start`, mm.
    along0: f32,
    /// Reference frame for the around-branch angle: `ref_u` is angle 0, `ref_v = axis × ref_u`.
    ref_u: Vec3,
    ref_v: Vec3,
    wall: Option<Wall>,
    /// Lipschitz bound of the modulated distance.
    lipschitz: f32,
    /// Lipschitz bound of the raw cone distance.
    lipschitz_raw: f32,
    /// How far inside the raw cone (mm) the final surface can lie near this segment.
    inward_mm: f32,
    /// How far outside the raw cone (mm) the final surface can lie near this segment.
    outward_mm: f32,
    /// Distance from the raw cone beyond which the segment cannot change the field where it
    /// matters (near the zero set).
    reach_mm: f32,
    r_max: f32,
}

/// Membranous wall and cartilage rings of a trachea or main-bronchus segment.
#[derive(Clone, Copy, Debug)]
struct Wall {
    /// Unit posterior direction perpendicular to the axis (zero if the axis is antero-posterior).
    posterior: Vec3,
    /// `1 - membranous_flattening`: the flat wall lies at `keep × r` from the axis.
    keep: f32,
    /// Blend radius of the smooth maximum with the flat wall, mm.
    smooth_mm: f32,
    ring_depth_mm: f32,
    /// Ring `k` is centred at `(k + 0.5) × spacing` along the branch; present for
    /// `ring_first ≤ k ≤ ring_last`.
    ring_first: i32,
    ring_last: i32,
}

/// A parent with its children, joined by a smooth minimum.
#[derive(Clone, Debug)]
struct Junction {
    blend_mm: f32,
    /// Branch ids: parent first, then the children in tree order.
    members: Vec<u32>,
}

/// The evaluation plan of one hash cell: its segments grouped by branch, and the junction
/// groups those branches form.
#[derive(Clone, Debug, Default)]
pub(crate) struct Plan {
    /// Segment ids, ascending (so the segments of one branch are contiguous).
    segs: Vec<u32>,
    /// Exclusive end in `segs` of each branch run.
    run_end: Vec<u32>,
    /// Junction groups: blend radius and the range of `members` they use.
    groups: Vec<(f32, u32, u32)>,
    /// Run indices of each group's members, in junction order.
    members: Vec<u32>,
    /// Largest Lipschitz bound of the modulated distances of `segs`.
    pub(crate) lipschitz: f32,
    /// Smallest radius of any segment of `segs`, mm.
    pub(crate) r_min_mm: f32,
}

/// A hash cell: its key, whether the surface may pass through it, and its plan.
#[derive(Clone, Debug)]
pub(crate) struct Cell {
    pub(crate) key: u64,
    /// True when some segment's shell (the band the surface can lie in) reaches the cell.
    pub(crate) shell: bool,
    pub(crate) plan: Plan,
}

/// Mucosal undulation: one octave of seeded OpenSimplex noise.
///
/// One octave, not two: at the default 0.06 mm amplitude a second octave (half the amplitude,
/// twice the frequency) would move the wall by 0.02 mm, a twentieth of a voxel, which the grid
/// cannot show, while it cost a seventh of the field evaluation time.
#[derive(Clone, Debug)]
struct Undulation {
    noise: OpenSimplex,
    frequency_per_mm: f64,
    amplitude_mm: f32,
}

impl Undulation {
    fn value_mm(&self, p: Vec3) -> f32 {
        let f = self.frequency_per_mm;
        let q = [f64::from(p.x) * f, f64::from(p.y) * f, f64::from(p.z) * f];
        let n = self.noise.get(q);
        // Clamped so that the amplitude is a hard bound, which the extractor's culling relies on.
        n.clamp(-1.0, 1.0) as f32 * self.amplitude_mm
    }
}

/// What the field says about one point: its value and the segment that dominates it there.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FieldSample {
    /// Field value, mm: negative in the lumen, positive in the wall, about the signed distance
    /// to the surface near it; [`LumenField::FAR_MM`] far outside every airway.
    pub value_mm: f32,
    /// The branch whose segment dominates the smooth union here (0 far from every airway).
    pub branch: u32,
    /// Arc length along that branch's centerline at the point's projection, mm.
    pub along_mm: f32,
    /// Angle around that branch's centerline in `[0, 2π)`, from the branch's reference
    /// direction (posterior projected perpendicular to the branch start, parallel-transported).
    pub around_rad: f32,
}

/// The implicit lumen surface of an airway tree (see the module documentation).
#[derive(Clone, Debug)]
pub struct LumenField {
    segments: Vec<Segment>,
    junctions: Vec<Junction>,
    /// Junctions each branch takes part in (as parent and as child); `u32::MAX` = none.
    branch_junctions: Vec<[u32; 2]>,
    cells: Vec<Cell>,
    undulation: Option<Undulation>,
    ring_spacing_mm: f32,
    ring_width_mm: f32,
    voxel_mm: f32,
}

/// Packs integer cell coordinates into a sortable key (21 bits per axis, z fastest).
pub(crate) fn cell_key(c: [i32; 3]) -> u64 {
    const OFF: i64 = 1 << 20;
    let f = |v: i32| (i64::from(v) + OFF) as u64 & 0x1f_ffff;
    (f(c[0]) << 42) | (f(c[1]) << 21) | f(c[2])
}

/// Inverse of [`cell_key`].
pub(crate) fn cell_coords(key: u64) -> [i32; 3] {
    const OFF: i64 = 1 << 20;
    let g = |v: u64| ((v & 0x1f_ffff) as i64 - OFF) as i32;
    [g(key >> 42), g(key >> 21), g(key)]
}

/// Polynomial smooth minimum (quadratic); `k` is the blend radius, 0 gives `min`.
/// Its gradient is a convex combination of the arguments' gradients, so it keeps their
/// Lipschitz bound, and it never lies more than `k / 4` below `min(a, b)`.
#[inline]
fn smin(a: f32, b: f32, k: f32) -> f32 {
    if k <= 0.0 {
        return a.min(b);
    }
    let h = (k - (a - b).abs()).max(0.0) / k;
    a.min(b) - h * h * k * 0.25
}

/// Polynomial smooth maximum, the mirror of [`smin`].
#[inline]
fn smax(a: f32, b: f32, k: f32) -> f32 {
    -smin(-a, -b, k)
}

#[inline]
fn smoothstep(e0: f32, e1: f32, x: f32) -> f32 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

impl Segment {
    /// Projection parameter, offset from the axis and interpolated radius at `p`.
    #[inline]
    fn project(&self, p: Vec3) -> (f32, Vec3, f32) {
        let ap = p - self.start;
        let t = (ap.dot(self.axis) * self.inv_len).clamp(0.0, 1.0);
        let rel = ap - self.axis * (t * self.len);
        (t, rel, self.r0 + self.dr * t)
    }

    /// Distance to the bare rounded cone.
    #[inline]
    fn raw_mm(&self, p: Vec3) -> f32 {
        let (_, rel, r) = self.project(p);
        rel.length() - r
    }
}

impl LumenField {
    /// The value far outside every airway (beyond every segment's reach).
    pub const FAR_MM: f32 = 1.0e3;

    /// Builds the field of `tree` with the modulations and grid spacing of `params`.
    ///
    /// Fails on invalid parameters and on trees that cannot be meshed (no branches, a branch
    /// without points, mismatched point and radius counts, non-finite or non-positive values,
    /// children that do not exist).
    pub fn new(tree: &AirwayTree, params: &MeshParams) -> Result<Self, MeshError> {
        params.validate()?;
        check_tree(tree)?;
        let h = params.voxel_mm;

        // Junctions, and each branch's membership.
        let mut junctions = Vec::new();
        let mut branch_junctions = vec![[u32::MAX; 2]; tree.branches.len()];
        for (bi, b) in tree.branches.iter().enumerate() {
            if b.children.is_empty() {
                continue;
            }
            let mut members = vec![bi as u32];
            let mut r_min = b.radii_mm.last().copied().unwrap_or(0.0);
            for &c in &b.children {
                members.push(c);
                let child = &tree.branches[c as usize];
                r_min = r_min.min(child.radii_mm.first().copied().unwrap_or(0.0));
            }
            let id = junctions.len() as u32;
            for &m in &members {
                let slot = &mut branch_junctions[m as usize];
                if slot[0] == u32::MAX {
                    slot[0] = id;
                } else if slot[1] == u32::MAX && slot[0] != id {
                    slot[1] = id;
                }
            }
            junctions.push(Junction {
                blend_mm: params.blend_fraction * r_min,
                members,
            });
        }

        let r_min_tree = tree
            .branches
            .iter()
            .flat_map(|b| b.radii_mm.iter().copied())
            .fold(f32::INFINITY, f32::min);
        let amplitude_mm = params
            .mucosa_amplitude_mm
            .min(MAX_MODULATION_FRACTION * r_min_tree);
        let undulation = (amplitude_mm > 0.0).then(|| {
            let mut rng = seed::stream(tree.seed, "mesh.noise", 0);
            Undulation {
                noise: OpenSimplex::new(rng.random()),
                frequency_per_mm: f64::from(params.mucosa_frequency_per_mm),
                amplitude_mm,
            }
        });

        let mut segments = Vec::new();
        for (bi, b) in tree.branches.iter().enumerate() {
            push_branch_segments(
                &mut segments,
                bi as u32,
                b,
                tree.branches[bi].generation,
                params,
            );
        }

        // Bounds that make the cell plans exact near the surface.
        let lipschitz_max = segments.iter().map(|s| s.lipschitz).fold(1.0, f32::max);
        // Values within this of zero are used by the extractor (crossed edges, refinement).
        let band_mm = lipschitz_max * 3f32.sqrt() * h + 4.0 * amplitude_mm;
        for s in &mut segments {
            let mut blend = 0.0f32;
            let mut bulge = 0.0f32;
            for &j in &branch_junctions[s.branch as usize] {
                if let Some(jn) = junctions.get(j as usize) {
                    blend = blend.max(jn.blend_mm);
                    bulge = bulge.max((jn.members.len() - 1) as f32 * jn.blend_mm * 0.25);
                }
            }
            s.inward_mm += amplitude_mm;
            s.outward_mm = bulge + amplitude_mm;
            // A segment further than this (raw distance) from a point cannot change the field
            // there by a smooth or hard minimum wherever the value is within `band_mm` of zero,
            // nor flip its sign anywhere: past `band + blend` a smooth minimum is a plain
            // minimum, and the second `blend + bulge` keeps a smooth minimum of two values above
            // the band from dipping below zero.
            s.reach_mm = band_mm + 2.0 * blend + bulge + 0.5 * h;
        }

        let mut field = Self {
            segments,
            junctions,
            branch_junctions,
            cells: Vec::new(),
            undulation,
            ring_spacing_mm: params.cartilage_ring_spacing_mm,
            ring_width_mm: params.cartilage_ring_width_mm,
            voxel_mm: h,
        };
        field.cells = field.build_cells();
        Ok(field)
    }

    /// Grid spacing the field's cells were built for, mm.
    pub fn voxel_mm(&self) -> f32 {
        self.voxel_mm
    }

    /// Edge of one hash cell, mm.
    pub(crate) fn cell_mm(&self) -> f32 {
        self.voxel_mm * CELL as f32
    }

    /// Amplitude of the mucosal undulation actually used, mm (0 when off).
    pub fn undulation_amplitude_mm(&self) -> f32 {
        self.undulation.as_ref().map_or(0.0, |u| u.amplitude_mm)
    }

    /// All hash cells, sorted by key.
    pub(crate) fn cells(&self) -> &[Cell] {
        &self.cells
    }

    /// The cell with this key, if any segment reaches it.
    pub(crate) fn cell(&self, key: u64) -> Option<&Cell> {
        self.cells
            .binary_search_by_key(&key, |c| c.key)
            .ok()
            .map(|i| &self.cells[i])
    }

    /// The plan that owns `p` (the cell containing it), if any.
    fn plan_at(&self, p: Vec3) -> Option<&Plan> {
        let s = 1.0 / self.cell_mm();
        let c = [(p.x * s).floor(), (p.y * s).floor(), (p.z * s).floor()];
        if c.iter()
            .any(|v| !v.is_finite() || v.abs() >= (1 << 20) as f32)
        {
            return None;
        }
        self.cell(cell_key([c[0] as i32, c[1] as i32, c[2] as i32]))
            .map(|c| &c.plan)
    }

    /// Field value at `p`, mm: negative in the lumen, positive in the wall.
    pub fn value_mm(&self, p: Vec3) -> f32 {
        match self.plan_at(p) {
            Some(plan) => self.eval_plan(plan, p, f32::INFINITY).0,
            None => Self::FAR_MM,
        }
    }

    /// Unit outward normal at `p`: the normalised field gradient (by a tetrahedral central
    /// difference of step `voxel_mm / 8`), pointing out of the lumen into the wall. Zero where
    /// the gradient vanishes.
    pub fn normal(&self, p: Vec3) -> Vec3 {
        self.normal_with(p, |q| self.value_mm(q))
    }

    /// Gradient direction by the four-point tetrahedral stencil, with `f` the field.
    pub(crate) fn normal_with(&self, p: Vec3, f: impl Fn(Vec3) -> f32) -> Vec3 {
        let e = self.voxel_mm * 0.125;
        let k = [
            Vec3::new(1.0, -1.0, -1.0),
            Vec3::new(-1.0, -1.0, 1.0),
            Vec3::new(-1.0, 1.0, -1.0),
            Vec3::new(1.0, 1.0, 1.0),
        ];
        let mut g = Vec3::ZERO;
        for d in k {
            g += d * f(p + d * e);
        }
        g.normalize_or_zero()
    }

    /// Outward normal and [`FieldSample`] at `p`, with one cell lookup for all five
    /// evaluations (the stencil's points lie within the cell's margin).
    pub(crate) fn attributes(&self, p: Vec3) -> (Vec3, FieldSample) {
        let Some(plan) = self.plan_at(p) else {
            return (Vec3::ZERO, self.describe(p, Self::FAR_MM, u32::MAX));
        };
        let (value_mm, seg) = self.eval_plan(plan, p, f32::INFINITY);
        let normal = self.normal_with(p, |q| self.eval_plan(plan, q, f32::INFINITY).0);
        (normal, self.describe(p, value_mm, seg))
    }

    /// Value, dominating branch and surface coordinates at `p`.
    pub fn sample(&self, p: Vec3) -> FieldSample {
        let Some(plan) = self.plan_at(p) else {
            return FieldSample {
                value_mm: Self::FAR_MM,
                branch: 0,
                along_mm: 0.0,
                around_rad: 0.0,
            };
        };
        let (value_mm, seg) = self.eval_plan(plan, p, f32::INFINITY);
        self.describe(p, value_mm, seg)
    }

    /// Surface coordinates of `p` on segment `seg`.
    pub(crate) fn describe(&self, p: Vec3, value_mm: f32, seg: u32) -> FieldSample {
        let Some(s) = self.segments.get(seg as usize) else {
            return FieldSample {
                value_mm,
                branch: 0,
                along_mm: 0.0,
                around_rad: 0.0,
            };
        };
        let (t, rel, _) = s.project(p);
        let mut around = rel.dot(s.ref_v).atan2(rel.dot(s.ref_u));
        if around < 0.0 {
            around += 2.0 * PI;
        }
        if around >= 2.0 * PI {
            around = 0.0;
        }
        FieldSample {
            value_mm,
            branch: s.branch,
            along_mm: s.along0 + t * s.len,
            around_rad: around,
        }
    }

    /// Evaluates a plan at `p`. The undulation is skipped (the value then errs by at most its
    /// amplitude) where the rest of the field is further than `noise_band_mm` from zero: the
    /// extractor only needs signs there. Returns the value and the dominating segment.
    #[inline]
    pub(crate) fn eval_plan(&self, plan: &Plan, p: Vec3, noise_band_mm: f32) -> (f32, u32) {
        const STACK: usize = 48;
        let runs = plan.run_end.len();
        if runs <= STACK {
            let mut buf = [(0.0f32, 0u32); STACK];
            self.eval_plan_in(plan, p, noise_band_mm, &mut buf[..runs])
        } else {
            let mut buf = vec![(0.0f32, 0u32); runs];
            self.eval_plan_in(plan, p, noise_band_mm, &mut buf)
        }
    }

    fn eval_plan_in(
        &self,
        plan: &Plan,
        p: Vec3,
        noise_band_mm: f32,
        runs: &mut [(f32, u32)],
    ) -> (f32, u32) {
        let mut start = 0usize;
        for (run, &end) in runs.iter_mut().zip(&plan.run_end) {
            let mut best = (f32::INFINITY, u32::MAX);
            for &si in &plan.segs[start..end as usize] {
                let d = self.segment_mm(&self.segments[si as usize], p);
                if d < best.0 {
                    best = (d, si);
                }
            }
            if let Some(s) = self.segments.get(best.1 as usize) {
                best.0 += self.ring_mm(s, p);
            }
            *run = best;
            start = end as usize;
        }
        let mut value = f32::INFINITY;
        let mut dominant = u32::MAX;
        for &(k, m0, m1) in &plan.groups {
            let mut v = f32::INFINITY;
            let mut dom = (f32::INFINITY, u32::MAX);
            for (i, &m) in plan.members[m0 as usize..m1 as usize].iter().enumerate() {
                let (d, s) = runs[m as usize];
                v = if i == 0 { d } else { smin(v, d, k) };
                if d < dom.0 {
                    dom = (d, s);
                }
            }
            if v < value {
                value = v;
                dominant = dom.1;
            }
        }
        if let Some(u) = &self.undulation
            && value.abs() <= noise_band_mm
        {
            value += u.value_mm(p);
        }
        (value, dominant)
    }

    /// Distance of one segment's rounded cone, flattened on the posterior side for the trachea
    /// and main bronchi.
    #[inline]
    fn segment_mm(&self, s: &Segment, p: Vec3) -> f32 {
        let (_, rel, r) = s.project(p);
        let d = rel.length() - r;
        match &s.wall {
            Some(w) => smax(d, rel.dot(w.posterior) - w.keep * r, w.smooth_mm),
            None => d,
        }
    }

    /// Height of the cartilage ridge at `p` on segment `s` (0 off the rings). Applied to a
    /// branch after the minimum over its segments, with the winning segment's arc length, so a
    /// ring crossing a segment joint is not notched by the neighbouring segment's end cap.
    #[inline]
    fn ring_mm(&self, s: &Segment, p: Vec3) -> f32 {
        let Some(w) = &s.wall else {
            return 0.0;
        };
        if w.ring_depth_mm <= 0.0 {
            return 0.0;
        }
        let (t, rel, r) = s.project(p);
        let along = s.along0 + t * s.len;
        let k = (along / self.ring_spacing_mm).floor();
        if k < w.ring_first as f32 || k > w.ring_last as f32 {
            return 0.0;
        }
        let x = along - (k + 0.5) * self.ring_spacing_mm;
        let half = 0.5 * self.ring_width_mm;
        if x.abs() >= half {
            return 0.0;
        }
        let c_shape = 1.0 - smoothstep(RING_U0, RING_U1, rel.dot(w.posterior) / r);
        w.ring_depth_mm * c_shape * 0.5 * (1.0 + (PI * x / half).cos())
    }

    /// Buckets the segments into cells (see the module documentation).
    fn build_cells(&self) -> Vec<Cell> {
        let cell = self.cell_mm();
        let half_diag = 0.5 * 3f32.sqrt() * cell;
        let mut pairs: Vec<(u64, u32, bool)> = self
            .segments
            .par_iter()
            .enumerate()
            .flat_map_iter(|(si, s)| {
                let end = s.start + s.axis * s.len;
                let grow = s.r_max + s.lipschitz_raw * half_diag + s.reach_mm;
                let c0 = ((s.start.min(end) - Vec3::splat(grow)) / cell).floor();
                let c1 = ((s.start.max(end) + Vec3::splat(grow)) / cell).floor();
                let include = s.lipschitz_raw * half_diag + s.reach_mm;
                let shell_in = -(s.inward_mm + s.lipschitz_raw * half_diag);
                let shell_out = s.outward_mm + s.lipschitz_raw * half_diag;
                let mut out = Vec::new();
                for cx in c0.x as i32..=c1.x as i32 {
                    for cy in c0.y as i32..=c1.y as i32 {
                        for cz in c0.z as i32..=c1.z as i32 {
                            let centre = (Vec3::new(cx as f32, cy as f32, cz as f32) + 0.5) * cell;
                            let d = s.raw_mm(centre);
                            if d <= include {
                                let shell = d >= shell_in && d <= shell_out;
                                out.push((cell_key([cx, cy, cz]), si as u32, shell));
                            }
                        }
                    }
                }
                out
            })
            .collect();
        pairs.par_sort_unstable_by_key(|&(k, s, _)| (k, s));
        let mut ranges = Vec::new();
        let mut i = 0;
        while i < pairs.len() {
            let mut j = i;
            while j < pairs.len() && pairs[j].0 == pairs[i].0 {
                j += 1;
            }
            ranges.push((i, j));
            i = j;
        }
        ranges
            .par_iter()
            .map(|&(i, j)| Cell {
                key: pairs[i].0,
                shell: pairs[i..j].iter().any(|p| p.2),
                plan: self.build_plan(pairs[i..j].iter().map(|p| p.1).collect()),
            })
            .collect()
    }

    /// Groups a cell's segments into branch runs and junction groups.
    fn build_plan(&self, segs: Vec<u32>) -> Plan {
        let mut run_end = Vec::new();
        let mut run_branch = Vec::new();
        let mut lipschitz = 1.0f32;
        let mut r_min_mm = f32::INFINITY;
        for (i, &si) in segs.iter().enumerate() {
            let s = &self.segments[si as usize];
            lipschitz = lipschitz.max(s.lipschitz);
            r_min_mm = r_min_mm.min(s.r0.min(s.r0 + s.dr));
            if run_branch.last() != Some(&s.branch) {
                if i > 0 {
                    run_end.push(i as u32);
                }
                run_branch.push(s.branch);
            }
        }
        if !segs.is_empty() {
            run_end.push(segs.len() as u32);
        }
        let run_of = |b: u32| run_branch.iter().position(|&x| x == b);
        let mut junction_ids: Vec<u32> = run_branch
            .iter()
            .flat_map(|&b| self.branch_junctions[b as usize])
            .filter(|&j| j != u32::MAX)
            .collect();
        junction_ids.sort_unstable();
        junction_ids.dedup();
        let mut groups = Vec::new();
        let mut members = Vec::new();
        for j in junction_ids {
            let jn = &self.junctions[j as usize];
            let m0 = members.len() as u32;
            members.extend(
                jn.members
                    .iter()
                    .filter_map(|&b| run_of(b).map(|r| r as u32)),
            );
            groups.push((jn.blend_mm, m0, members.len() as u32));
        }
        // Branches in no junction (a tree of one branch) form groups of their own.
        for (r, &b) in run_branch.iter().enumerate() {
            if self.branch_junctions[b as usize][0] == u32::MAX {
                let m0 = members.len() as u32;
                members.push(r as u32);
                groups.push((0.0, m0, m0 + 1));
            }
        }
        Plan {
            segs,
            run_end,
            groups,
            members,
            lipschitz,
            r_min_mm,
        }
    }
}

/// Rejects trees the field cannot represent; the error names the branch and the problem.
fn check_tree(tree: &AirwayTree) -> Result<(), MeshError> {
    if tree.branches.is_empty() {
        return Err(MeshError::EmptyTree);
    }
    let n = tree.branches.len();
    for (i, b) in tree.branches.iter().enumerate() {
        let bad = |reason: String| MeshError::InvalidTree {
            branch: i as u32,
            reason,
        };
        if b.points_mm.is_empty() {
            return Err(bad("has no centerline points".into()));
        }
        if b.points_mm.len() != b.radii_mm.len() {
            return Err(bad(format!(
                "has {} points but {} radii",
                b.points_mm.len(),
                b.radii_mm.len()
            )));
        }
        if let Some(p) = b
            .points_mm
            .iter()
            .find(|p| !p.is_finite() || p.abs().max_element() > MAX_COORD_MM)
        {
            return Err(bad(format!(
                "has point {p} outside the supported ±{MAX_COORD_MM} mm"
            )));
        }
        if let Some(r) = b.radii_mm.iter().find(|r| !(r.is_finite() && **r > 0.0)) {
            return Err(bad(format!(
                "has radius {r}; radii must be positive and finite"
            )));
        }
        if let Some(c) = b
            .children
            .iter()
            .find(|&&c| c as usize >= n || c as usize == i)
        {
            return Err(bad(format!(
                "lists child {c}, which is not another branch of the tree"
            )));
        }
    }
    Ok(())
}

/// Appends the segments of branch `bi` (a zero-length one for a single-point branch).
fn push_branch_segments(
    out: &mut Vec<Segment>,
    bi: u32,
    b: &crate::anatomy::Branch,
    generation: u32,
    params: &MeshParams,
) {
    let pts = &b.points_mm;
    let radii = &b.radii_mm;
    let n_seg = pts.len().saturating_sub(1).max(1);
    let length: f32 = pts.windows(2).map(|w| w[0].distance(w[1])).sum();
    let r_branch_min = radii.iter().copied().fold(f32::INFINITY, f32::min);
    let r_branch_max = radii.iter().copied().fold(0.0, f32::max);
    let has_wall = generation <= 1;
    let spacing = params.cartilage_ring_spacing_mm;
    let ring_depth_mm = params
        .cartilage_ring_depth_mm
        .min(MAX_MODULATION_FRACTION * r_branch_min);
    // Rings keep one radius clear of both ends, where the branch blends into its neighbours.
    let r_first = radii.first().copied().unwrap_or(0.0);
    let r_last = radii.last().copied().unwrap_or(0.0);
    let ring_first = (r_first / spacing - 0.5).ceil() as i32;
    let ring_last = ((length - r_last) / spacing - 0.5).floor() as i32;

    let mut along = 0.0f32;
    let mut ref_u = Vec3::ZERO;
    for i in 0..n_seg {
        let a = pts[i];
        let (e, ra, rb) = if pts.len() >= 2 {
            (pts[i + 1], radii[i], radii[i + 1])
        } else {
            (pts[0], radii[0], radii[0])
        };
        let len = a.distance(e);
        let (axis, inv_len) = if len > 1e-6 {
            ((e - a) / len, 1.0 / len)
        } else {
            (Vec3::NEG_Z, 0.0)
        };
        // Parallel transport of the around-angle reference; restart from posterior (or superior
        // for a branch heading posteriorly) when it degenerates.
        let mut u = ref_u - axis * ref_u.dot(axis);
        if u.length() < 0.3 {
            u = Vec3::Y - axis * axis.y;
            if u.length() < 0.3 {
                u = Vec3::Z - axis * axis.z;
            }
        }
        let u = u.normalize_or_zero();
        ref_u = u;
        let slope = (rb - ra).abs() * inv_len;
        let r_max = ra.max(rb);
        let mut lipschitz = 1.0 + slope;
        let mut inward_mm = 0.0;
        let wall = has_wall.then(|| {
            let posterior = (Vec3::Y - axis * axis.y).normalize_or_zero();
            let smooth_mm = 0.5 * params.membranous_flattening * r_branch_max;
            let ring_depth = if ring_first <= ring_last {
                ring_depth_mm
            } else {
                0.0
            };
            lipschitz += ring_depth
                * (RING_SLOPE_U * (1.0 + 0.6 * slope) / r_branch_min
                    + PI / params.cartilage_ring_width_mm);
            inward_mm = params.membranous_flattening * r_max + 0.25 * smooth_mm + ring_depth;
            Wall {
                posterior,
                keep: 1.0 - params.membranous_flattening,
                smooth_mm,
                ring_depth_mm: ring_depth,
                ring_first,
                ring_last,
            }
        });
        out.push(Segment {
            start: a,
            axis,
            len: if inv_len > 0.0 { len } else { 0.0 },
            inv_len,
            r0: ra,
            dr: rb - ra,
            branch: bi,
            along0: along,
            ref_u: u,
            ref_v: axis.cross(u),
            wall,
            lipschitz,
            lipschitz_raw: 1.0 + slope,
            inward_mm,
            outward_mm: 0.0,
            reach_mm: 0.0,
            r_max,
        });
        along += len;
    }
}
