//! Ray casting against the airway mesh: a BVH with closest-hit, any-hit, closest-point and
//! inside/outside queries.
//!
//! The hierarchy ([`Bvh`]) is built once per mesh with a binned surface-area heuristic and stored
//! as two flat `#[repr(C)]` arrays that a GPU renderer can upload unchanged. Queries are
//! single-ray, allocation-free and deterministic (a fixed traversal order; ties keep the first
//! triangle found).
//!
//! ```
//! use bronchosim::{mesh::TriMesh, raycast::Bvh};
//! use glam::Vec3;
//! let mesh = TriMesh {
//!     positions_mm: vec![Vec3::new(-1.0, -1.0, 5.0), Vec3::new(1.0, -1.0, 5.0), Vec3::new(0.0, 1.0, 5.0)],
//!     normals: vec![Vec3::Z; 3],
//!     branch_ids: vec![0; 3],
//!     surface_coords: vec![[0.0, 0.0]; 3],
//!     triangles: vec![[0, 1, 2]],
//! };
//! let bvh = Bvh::new(&mesh)?;
//! let hit = bvh.intersect(Vec3::ZERO, Vec3::Z, 100.0).expect("hits the triangle");
//! assert!((hit.t_mm - 5.0).abs() < 1e-6);
//! # Ok::<(), bronchosim::raycast::RaycastError>(())
//! ```

#[cfg(test)]
/// Uniform numbers in `[-1, 1]` from a xorshift32 stream seeded with `state`: enough spread for
/// the geometry of the bit-exactness tests, with no dependency on the seeding scheme.
pub(crate) fn xorshift_unit(mut state: u32) -> impl FnMut() -> f32 {
    move || {
        state ^= state << 13;
        state ^= state >> 17;
        state ^= state << 5;
        (state as f32 / u32::MAX as f32) * 2.0 - 1.0
    }
}

mod batch;
mod block;
mod bvh;
mod eye_cut;
mod primary;
pub mod shapes;
mod triangle;
mod wide;
mod wide_traverse;

pub use batch::RayBatch;
pub use bvh::{Bvh, BvhNode, BvhTriangle, MAX_DEPTH};
pub use eye_cut::EyeCut;
pub use primary::{MIN_GRID_Z, PrimaryGrid, PrimaryView};

use block::LaneShear;
use glam::Vec3;
use triangle::{WatertightRay, closest_point_on_triangle};

/// Why a BVH could not be built.
#[derive(Debug, thiserror::Error)]
pub enum RaycastError {
    /// The mesh has no triangles.
    #[error("mesh has no triangles: a BVH needs at least one")]
    EmptyMesh,
    /// More triangles than the 32-bit node layout can address.
    #[error("mesh has {count} triangles: at most 2147483647 allowed")]
    TooManyTriangles {
        /// The triangle count.
        count: usize,
    },
    /// A triangle refers to a vertex that does not exist.
    #[error("mesh triangle {triangle} uses vertex {index}: allowed 0..{vertex_count}")]
    IndexOutOfRange {
        /// The triangle.
        triangle: usize,
        /// The bad index.
        index: u32,
        /// Number of vertices.
        vertex_count: usize,
    },
    /// A vertex position is NaN or infinite.
    #[error("mesh vertex {vertex} position {value} is not finite")]
    NonFiniteVertex {
        /// The vertex.
        vertex: usize,
        /// Its position, as written.
        value: String,
    },
}

/// The closest hit along a ray.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Ray parameter of the hit: millimetres along the ray when its direction is unit length.
    pub t_mm: f32,
    /// Index of the hit triangle in the source mesh.
    pub triangle: u32,
    /// Barycentric weight of the triangle's second corner: the hit point is
    /// `(1 - u - v)·a + u·b + v·c` for `[a, b, c] = mesh.triangles[triangle]`.
    pub u: f32,
    /// Barycentric weight of the third corner.
    pub v: f32,
}

/// The point of the mesh nearest to a query point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClosestPoint {
    /// The nearest surface point, world millimetres.
    pub point_mm: Vec3,
    /// The triangle it lies on (source mesh index).
    pub triangle: u32,
    /// Distance from the query point, millimetres.
    pub distance_mm: f32,
}

/// Traversal stack size: one entry per level is enough (see [`MAX_DEPTH`]).
const STACK: usize = MAX_DEPTH as usize + 1;

/// Squared chord between unit directions below which a packet counts as coherent (0.1 rad).
const COHERENT_CHORD2: f32 = 0.01;

/// Most rays [`Bvh::intersect_packet`] takes at once (an 8×8 pixel tile).
pub const PACKET_SIZE: usize = 16;

/// A ray with what the box and triangle tests reuse.
#[derive(Clone, Copy)]
struct PreparedRay {
    origin: Vec3,
    inv_dir: Vec3,
    tri: WatertightRay,
    /// The same shear for the wide tree's eight-triangle blocks.
    lanes: LaneShear,
}

impl PreparedRay {
    /// Fills unused packet slots; never traversed.
    const PLACEHOLDER: PreparedRay = PreparedRay {
        origin: Vec3::ZERO,
        inv_dir: Vec3::ZERO,
        tri: WatertightRay::PLACEHOLDER,
        lanes: LaneShear::PLACEHOLDER,
    };

    /// Whether [`Self::new`] prepares the ray: a finite origin and a finite, non-zero direction.
    #[inline(always)]
    fn accepts(origin: Vec3, dir: Vec3) -> bool {
        origin.is_finite() && dir.is_finite() && dir != Vec3::ZERO
    }

    fn new(origin: Vec3, dir: Vec3) -> Option<Self> {
        if !Self::accepts(origin, dir) {
            return None;
        }
        Some(Self {
            origin,
            inv_dir: dir.recip(),
            tri: WatertightRay::new(origin, dir),
            lanes: LaneShear::new(dir),
        })
    }

    /// Entry parameter of the ray into a node's box within `[t_min, t_max]`, if it enters.
    ///
    /// The far distance is widened by `1 + 2γ₃` (Ize, "Robust BVH Ray Traversal", JCGT 2013) so
    /// that rounding never culls a box the ray grazes.
    #[inline(always)]
    fn enter(&self, node: &BvhNode, t_min: f32, t_max: f32) -> Option<f32> {
        let lo = (Vec3::from_array(node.min) - self.origin) * self.inv_dir;
        let hi = (Vec3::from_array(node.max) - self.origin) * self.inv_dir;
        // `min`/`max` ignore the NaN of a zero direction on a slab boundary (0·∞).
        let near = lo.min(hi).max_element().max(t_min);
        let far = lo.max(hi).min_element().min(t_max) * (1.0 + 2.0 * GAMMA3);
        (near <= far).then_some(near)
    }
}

/// γ₃ = 3ε/(1 − 3ε) with ε = 2⁻²⁴: the bound on the relative error of three f32 operations.
const GAMMA3: f32 = 3.0 * (f32::EPSILON * 0.5) / (1.0 - 3.0 * (f32::EPSILON * 0.5));

/// Squared distance from `p` to a node's box (0 inside).
#[inline]
fn box_distance_squared(node: &BvhNode, p: Vec3) -> f32 {
    let lo = Vec3::from_array(node.min);
    let hi = Vec3::from_array(node.max);
    let d = (lo - p).max(p - hi).max(Vec3::ZERO);
    d.length_squared()
}

#[inline(always)]
fn corners(t: &BvhTriangle) -> (Vec3, Vec3, Vec3) {
    (
        Vec3::from_array(t.v0),
        Vec3::from_array(t.v1),
        Vec3::from_array(t.v2),
    )
}

/// The fixed directions of [`Bvh::inside`]: irrational-looking, far from the axes and from each
/// other, so that a ray rarely grazes an edge of an axis-aligned or regular mesh.
const INSIDE_DIRECTIONS: [Vec3; 3] = [
    Vec3::new(0.577_215_7, 0.618_034, 0.533_107_4),
    Vec3::new(-0.690_298_4, 0.150_064_9, 0.707_795_6),
    Vec3::new(0.223_606_8, -0.894_427_2, -0.387_298_35),
];

impl Bvh {
    /// The closest hit of `origin + t·dir` with `0 < t ≤ t_max` (either side of a triangle).
    /// `dir` need not be unit length (then `t_mm` is in units of `dir`). `None` for no hit, a zero
    /// direction or non-finite input. Exact ties in `t` go to the lowest source triangle index, so
    /// the answer does not depend on the BVH's layout or traversal order.
    pub fn intersect(&self, origin: Vec3, dir: Vec3, t_max: f32) -> Option<Hit> {
        self.intersect_range(origin, dir, 0.0, t_max)
    }

    /// The closest hit with `t_min < t ≤ t_max` (ties as in [`Bvh::intersect`]).
    pub fn intersect_range(&self, origin: Vec3, dir: Vec3, t_min: f32, t_max: f32) -> Option<Hit> {
        let ray = PreparedRay::new(origin, dir)?;
        self.intersect_wide(&ray, t_min, t_max)
    }

    /// [`Bvh::intersect_range`] on the binary tree: the reference the wide traversal must equal.
    #[doc(hidden)]
    pub fn intersect_range_binary(
        &self,
        origin: Vec3,
        dir: Vec3,
        t_min: f32,
        t_max: f32,
    ) -> Option<Hit> {
        let ray = PreparedRay::new(origin, dir)?;
        let mut best_t = t_max;
        let mut best: Option<(u32, f32, f32)> = None;
        let nodes = &self.nodes;
        ray.enter(&nodes[0], t_min, best_t)?;
        // Stack entries: node index and the ray's entry parameter, to cull on pop.
        let mut stack = [(0u32, 0f32); STACK];
        let mut sp = 0usize;
        let mut node = &nodes[0];
        loop {
            if node.count > 0 {
                let first = node.left_or_first as usize;
                for tri in &self.triangles[first..first + node.count as usize] {
                    let (a, b, c) = corners(tri);
                    if let Some(h) = ray.tri.intersect(a, b, c, t_min, best_t)
                        && (h.t < best_t || best.is_none_or(|(i, _, _)| tri.triangle < i))
                    {
                        best_t = h.t;
                        best = Some((tri.triangle, h.u, h.v));
                    }
                }
            } else {
                let l = node.left_or_first as usize;
                let left = &nodes[l];
                let right = &nodes[l + 1];
                let tl = ray.enter(left, t_min, best_t);
                let tr = ray.enter(right, t_min, best_t);
                match (tl, tr) {
                    (Some(a), Some(b)) => {
                        // Nearer child first; the other waits with its entry distance.
                        let (near, far, t_far) = if a <= b {
                            (left, l + 1, b)
                        } else {
                            (right, l, a)
                        };
                        stack[sp] = (far as u32, t_far);
                        sp += 1;
                        node = near;
                        continue;
                    }
                    (Some(_), None) => {
                        node = left;
                        continue;
                    }
                    (None, Some(_)) => {
                        node = right;
                        continue;
                    }
                    (None, None) => {}
                }
            }
            // Pop the next node the ray may still reach before the best hit.
            loop {
                if sp == 0 {
                    return best.map(|(triangle, u, v)| Hit {
                        t_mm: best_t,
                        triangle,
                        u,
                        v,
                    });
                }
                sp -= 1;
                let (n, t_enter) = stack[sp];
                if t_enter <= best_t {
                    node = &nodes[n as usize];
                    break;
                }
            }
        }
    }

    /// Closest hits of up to [`PACKET_SIZE`] rays that share one origin (a tile of primary rays),
    /// traversing the hierarchy once for all of them: `hits[i]` gets exactly what
    /// `intersect_range(origin, dirs[i], t_min[i], t_max[i])` returns (same tie rule), at a
    /// fraction of the cost when the rays are coherent. Rays past `PACKET_SIZE` or past the
    /// shortest slice are left untouched. Directions need not be unit length.
    ///
    /// A node is skipped for the whole packet when it lies farther from the origin than every
    /// ray's current best hit, otherwise it is entered if any ray enters its box; as in Wald et
    /// al. (2001, "Interactive rendering with coherent ray tracing"), the scan starts at the first
    /// ray that entered the parent, since rays that missed a box miss its children too.
    pub fn intersect_packet(
        &self,
        origin: Vec3,
        dirs: &[Vec3],
        t_min: &[f32],
        t_max: &[f32],
        hits: &mut [Option<Hit>],
    ) {
        self.packet_binary(origin, dirs, t_min, t_max, hits, true);
    }

    /// [`Bvh::intersect_packet`] without the interval pre-test (for the bench's A/B).
    #[doc(hidden)]
    pub fn intersect_packet_binary(
        &self,
        origin: Vec3,
        dirs: &[Vec3],
        t_min: &[f32],
        t_max: &[f32],
        hits: &mut [Option<Hit>],
    ) {
        self.packet_binary(origin, dirs, t_min, t_max, hits, false);
    }

    /// The packet traversal of the binary tree; with `interval`, a node is first tested against
    /// the whole packet at once by interval arithmetic over the rays' inverse directions (Wald,
    /// Boulos and Shirley 2007, "Ray tracing deformable scenes using dynamic bounding volume
    /// hierarchies"), so a node no ray enters costs one test instead of one per ray.
    fn packet_binary(
        &self,
        origin: Vec3,
        dirs: &[Vec3],
        t_min: &[f32],
        t_max: &[f32],
        hits: &mut [Option<Hit>],
        interval: bool,
    ) {
        let n = dirs
            .len()
            .min(t_min.len())
            .min(t_max.len())
            .min(hits.len())
            .min(PACKET_SIZE);
        // Compact the valid rays into the first `m` slots.
        let mut slot = [0usize; PACKET_SIZE];
        let mut prepared = [PreparedRay::PLACEHOLDER; PACKET_SIZE];
        let mut length = [0f32; PACKET_SIZE];
        let mut lo = [0f32; PACKET_SIZE];
        let mut best_t = [0f32; PACKET_SIZE];
        let mut best: [Option<(u32, f32, f32)>; PACKET_SIZE] = [None; PACKET_SIZE];
        let mut m = 0;
        for i in 0..n {
            hits[i] = None;
            if let Some(r) = PreparedRay::new(origin, dirs[i]) {
                slot[m] = i;
                prepared[m] = r;
                length[m] = dirs[i].length();
                lo[m] = t_min[i];
                best_t[m] = t_max[i];
                m += 1;
            }
        }
        if m == 0 || !origin.is_finite() {
            return;
        }
        // The farthest any ray may still reach, in millimetres: a node farther from the origin
        // than this is behind every ray's best hit.
        let reach = |best_t: &[f32; PACKET_SIZE]| {
            (0..m).fold(f32::NEG_INFINITY, |acc, k| acc.max(best_t[k] * length[k]))
        };
        let mut max_t = reach(&best_t);
        let nodes = &self.nodes;
        // The packet's range of inverse directions per axis and of clip parameters: every ray's
        // slab parameters lie between the products with the range's ends (a product is monotone
        // in each factor, and so is rounding), so a box the range misses is missed by every ray.
        let mut inv_lo = Vec3::splat(f32::INFINITY);
        let mut inv_hi = Vec3::splat(f32::NEG_INFINITY);
        let mut t_lo = f32::INFINITY;
        for k in 0..m {
            inv_lo = inv_lo.min(prepared[k].inv_dir);
            inv_hi = inv_hi.max(prepared[k].inv_dir);
            t_lo = t_lo.min(lo[k]);
        }
        // The pre-test pays only for coherent packets (it rarely culls when the rays spread:
        // 4×4 tiles of a 32×32 frame are ≈ 15° across), so it is used when every direction is
        // within ≈ 5.7° (0.1 rad) of the first.
        let d0 = dirs[slot[0]].normalize_or_zero();
        let coherent = (1..m)
            .all(|k| (dirs[slot[k]].normalize_or_zero() - d0).length_squared() < COHERENT_CHORD2);
        let interval = interval && coherent && inv_lo.is_finite() && inv_hi.is_finite();
        let t_far =
            |best_t: &[f32; PACKET_SIZE]| (0..m).fold(f32::NEG_INFINITY, |a, k| a.max(best_t[k]));
        let mut t_hi = t_far(&best_t);

        // First ray at or after `first` that enters `node` before its best hit, with its entry.
        let scan =
            |node: &BvhNode, first: usize, best_t: &[f32; PACKET_SIZE], max_t: f32, t_hi: f32| {
                let d2 = box_distance_squared(node, origin);
                if d2 > max_t * max_t {
                    return None;
                }
                if interval {
                    let p0 = Vec3::from_array(node.min) - origin;
                    let p1 = Vec3::from_array(node.max) - origin;
                    let (a, b, c, d) = (p0 * inv_lo, p0 * inv_hi, p1 * inv_lo, p1 * inv_hi);
                    let near = a.min(b).min(c.min(d)).max_element().max(t_lo);
                    let far = a.max(b).max(c.max(d)).min_element().min(t_hi) * (1.0 + 2.0 * GAMMA3);
                    if near > far {
                        return None;
                    }
                }
                (first..m).find_map(|k| prepared[k].enter(node, lo[k], best_t[k]).map(|t| (k, t)))
            };

        let Some((k0, _)) = scan(&nodes[0], 0, &best_t, max_t, t_hi) else {
            return;
        };
        let mut stack = [(0u32, 0u8); STACK];
        let mut sp = 0usize;
        let mut node = &nodes[0];
        let mut first = k0;
        loop {
            if node.count > 0 {
                let start = node.left_or_first as usize;
                let leaf = &self.triangles[start..start + node.count as usize];
                for k in first..m {
                    // The first ray is known to enter; the others are checked before the tests.
                    if k != first && prepared[k].enter(node, lo[k], best_t[k]).is_none() {
                        continue;
                    }
                    for tri in leaf {
                        let (a, b, c) = corners(tri);
                        if let Some(h) = prepared[k].tri.intersect(a, b, c, lo[k], best_t[k])
                            && (h.t < best_t[k] || best[k].is_none_or(|(i, _, _)| tri.triangle < i))
                        {
                            best_t[k] = h.t;
                            best[k] = Some((tri.triangle, h.u, h.v));
                        }
                    }
                }
                max_t = reach(&best_t);
                t_hi = t_far(&best_t);
            } else {
                let l = node.left_or_first as usize;
                let left = scan(&nodes[l], first, &best_t, max_t, t_hi);
                let right = scan(&nodes[l + 1], first, &best_t, max_t, t_hi);
                match (left, right) {
                    (Some((kl, tl)), Some((kr, tr))) => {
                        // Nearer child first, judged by the lower-indexed ray's entry.
                        let left_first = if kl == kr { tl <= tr } else { kl < kr };
                        let (near, near_k, far, far_k) = if left_first {
                            (l, kl, l + 1, kr)
                        } else {
                            (l + 1, kr, l, kl)
                        };
                        stack[sp] = (far as u32, far_k as u8);
                        sp += 1;
                        node = &nodes[near];
                        first = near_k;
                        continue;
                    }
                    (Some((kl, _)), None) => {
                        node = &nodes[l];
                        first = kl;
                        continue;
                    }
                    (None, Some((kr, _))) => {
                        node = &nodes[l + 1];
                        first = kr;
                        continue;
                    }
                    (None, None) => {}
                }
            }
            // Pop the next node some ray may still reach before its best hit.
            loop {
                if sp == 0 {
                    for k in 0..m {
                        hits[slot[k]] = best[k].map(|(triangle, u, v)| Hit {
                            t_mm: best_t[k],
                            triangle,
                            u,
                            v,
                        });
                    }
                    return;
                }
                sp -= 1;
                let (n_idx, k) = stack[sp];
                let candidate = &nodes[n_idx as usize];
                if let Some((k, _)) = scan(candidate, usize::from(k), &best_t, max_t, t_hi) {
                    node = candidate;
                    first = k;
                    break;
                }
            }
        }
    }

    /// True when `origin + t·dir` hits any triangle with `0 < t ≤ t_max` (stops at the first).
    pub fn occluded(&self, origin: Vec3, dir: Vec3, t_max: f32) -> bool {
        let Some(ray) = PreparedRay::new(origin, dir) else {
            return false;
        };
        self.any_hit(&ray, 0.0, t_max, |_| true)
    }

    /// Number of triangle crossings of the half-line `origin + t·dir`, `t > 0`.
    pub fn crossings(&self, origin: Vec3, dir: Vec3) -> u32 {
        let Some(ray) = PreparedRay::new(origin, dir) else {
            return 0;
        };
        let mut n = 0;
        self.any_hit(&ray, 0.0, f32::INFINITY, |_| {
            n += 1;
            false
        });
        n
    }

    /// True when `p` is inside the closed surface: the majority vote of crossing parity along
    /// three fixed directions, so that one ray grazing an edge (counted twice or not at all)
    /// cannot flip the answer. Meaningful for watertight meshes only.
    pub fn inside(&self, p: Vec3) -> bool {
        let votes = INSIDE_DIRECTIONS
            .iter()
            .filter(|d| self.crossings(p, **d) % 2 == 1)
            .count();
        votes >= 2
    }

    /// The mesh point nearest to `p` (ties keep the first triangle found in a fixed traversal
    /// order). For non-finite `p` the answer is the first triangle's first corner at infinite
    /// distance.
    pub fn closest_point(&self, p: Vec3) -> ClosestPoint {
        let first = &self.triangles[0];
        let mut best = ClosestPoint {
            point_mm: Vec3::from_array(first.v0),
            triangle: first.triangle,
            distance_mm: f32::INFINITY,
        };
        if !p.is_finite() {
            return best;
        }
        let mut best_d2 = f32::INFINITY;
        let mut stack = [(0u32, 0f32); STACK];
        stack[0] = (0, box_distance_squared(&self.nodes[0], p));
        let mut sp = 1usize;
        while sp > 0 {
            sp -= 1;
            let (n, d2) = stack[sp];
            if d2 >= best_d2 {
                continue;
            }
            let node = &self.nodes[n as usize];
            if node.count > 0 {
                let first = node.left_or_first as usize;
                for tri in &self.triangles[first..first + node.count as usize] {
                    let (a, b, c) = corners(tri);
                    let q = closest_point_on_triangle(p, a, b, c);
                    let d2 = q.distance_squared(p);
                    if d2 < best_d2 {
                        best_d2 = d2;
                        best.point_mm = q;
                        best.triangle = tri.triangle;
                    }
                }
            } else {
                let l = node.left_or_first;
                let dl = box_distance_squared(&self.nodes[l as usize], p);
                let dr = box_distance_squared(&self.nodes[l as usize + 1], p);
                // Push the farther first so the nearer is searched first.
                let (near, far) = if dl <= dr {
                    ((l, dl), (l + 1, dr))
                } else {
                    ((l + 1, dr), (l, dl))
                };
                if far.1 < best_d2 {
                    stack[sp] = far;
                    sp += 1;
                }
                if near.1 < best_d2 {
                    stack[sp] = near;
                    sp += 1;
                }
            }
        }
        best.distance_mm = best_d2.sqrt();
        best
    }
}

#[cfg(test)]
mod tests;
