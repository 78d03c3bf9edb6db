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

mod bvh;
pub mod shapes;
mod triangle;

pub use bvh::{Bvh, BvhNode, BvhTriangle, MAX_DEPTH};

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

/// A ray with what the box and triangle tests reuse.
struct PreparedRay {
    origin: Vec3,
    inv_dir: Vec3,
    tri: WatertightRay,
}

impl PreparedRay {
    fn new(origin: Vec3, dir: Vec3) -> Option<Self> {
        if !(origin.is_finite() && dir.is_finite()) || dir == Vec3::ZERO {
            return None;
        }
        Some(Self {
            origin,
            inv_dir: dir.recip(),
            tri: WatertightRay::new(origin, dir),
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
    /// The closest hit of `origin + t·dir` with `0 < t < t_max` (either side of a triangle).
    /// `dir` need not be unit length (then `t_mm` is in units of `dir`). `None` for no hit, a zero
    /// direction or non-finite input.
    pub fn intersect(&self, origin: Vec3, dir: Vec3, t_max: f32) -> Option<Hit> {
        self.intersect_range(origin, dir, 0.0, t_max)
    }

    /// The closest hit with `t_min < t < t_max`.
    pub fn intersect_range(&self, origin: Vec3, dir: Vec3, t_min: f32, t_max: f32) -> Option<Hit> {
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
                for (k, tri) in self.triangles[first..first + node.count as usize]
                    .iter()
                    .enumerate()
                {
                    let (a, b, c) = corners(tri);
                    if let Some(h) = ray.tri.intersect(a, b, c, t_min, best_t) {
                        best_t = h.t;
                        best = Some(((first + k) as u32, h.u, h.v));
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
                    return best.map(|(leaf_index, u, v)| Hit {
                        t_mm: best_t,
                        triangle: self.triangles[leaf_index as usize].triangle,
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

    /// True when `origin + t·dir` hits any triangle with `0 < t < t_max` (stops at the first).
    pub fn occluded(&self, origin: Vec3, dir: Vec3, t_max: f32) -> bool {
        let Some(ray) = PreparedRay::new(origin, dir) else {
            return false;
        };
        self.any_hit(&ray, 0.0, t_max, |_| true)
    }

    /// Visits every triangle hit with `t` in `(t_min, t_max)` (in traversal order) until `visit`
    /// returns true; returns whether it did.
    fn any_hit(
        &self,
        ray: &PreparedRay,
        t_min: f32,
        t_max: f32,
        mut visit: impl FnMut(f32) -> bool,
    ) -> bool {
        let mut stack = [0u32; STACK];
        let mut sp = 0usize;
        stack[sp] = 0;
        sp += 1;
        while sp > 0 {
            sp -= 1;
            let node = &self.nodes[stack[sp] as usize];
            if ray.enter(node, t_min, t_max).is_none() {
                continue;
            }
            if node.count > 0 {
                let first = node.left_or_first as usize;
                for tri in &self.triangles[first..first + node.count as usize] {
                    let (a, b, c) = corners(tri);
                    if let Some(h) = ray.tri.intersect(a, b, c, t_min, t_max)
                        && visit(h.t)
                    {
                        return true;
                    }
                }
            } else {
                stack[sp] = node.left_or_first + 1;
                stack[sp + 1] = node.left_or_first;
                sp += 2;
            }
        }
        false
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
