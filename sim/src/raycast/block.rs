//! A leaf's triangles eight to a block, structure of arrays, and the watertight test of one ray
//! against a whole block in `f32x8` lanes.
//!
//! The CPU traversals of the wide tree spend about a fifth of a small frame in the triangle test
//! (`docs/benchmarks.md`, session 23). The scalar form ([`super::triangle::RayShear`]) writes the
//! ray's axis permutation as three row vectors so that a corner needs no data-dependent index:
//! nine dot products a triangle. Here the corners of eight triangles sit in lanes, so the
//! permutation picks whole vectors (`corner[kx]`) and the shear is the paper's
//! `A[kx] − Sx·A[kz]`: the same products and sums, and so the same hits, for eight triangles at
//! the cost of about one (two with 128-bit vectors only).
//!
//! Each leaf of the wide tree starts a new block (its triangles never share a block with
//! another leaf's), so a leaf of up to eight triangles (every leaf: `MAX_LEAF` is 8) is one test;
//! lanes past the leaf's end repeat its first triangle and are masked out.

use glam::Vec3;
use wide::{f32x4, f32x8};

use super::BvhTriangle;
use super::triangle::permutation;
use super::wide_traverse::BestHit;

/// Triangles a block holds.
pub(crate) const LANES: usize = 8;

/// Up to eight consecutive triangles of one leaf, corners as structure of arrays (320 bytes,
/// five cache lines).
#[repr(C, align(64))]
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct TriBlock {
    /// `corner[k][axis][lane]`: corner `k` of the lane's triangle, world millimetres.
    pub corner: [[[f32; LANES]; 3]; 3],
    /// Source triangle of each lane (what a hit reports).
    pub triangle: [u32; LANES],
}

/// The lanes of a block: one triangle each.
pub(crate) type Lanes = f32x8;

/// A block's corners relative to a ray origin: `[corner][axis]`, a lane per triangle.
pub(crate) type Corners = [[Lanes; 3]; 3];

impl TriBlock {
    /// The block of `tris` (one to eight triangles of one leaf, in order); the lanes past them
    /// repeat the first triangle, so they hold finite corners and never need the slow path.
    pub fn new(tris: &[BvhTriangle]) -> TriBlock {
        debug_assert!(!tris.is_empty() && tris.len() <= LANES);
        let mut block = TriBlock {
            corner: [[[0.0; LANES]; 3]; 3],
            triangle: [0; LANES],
        };
        for lane in 0..LANES {
            let t = tris.get(lane).unwrap_or(&tris[0]);
            for (k, v) in [t.v0, t.v1, t.v2].into_iter().enumerate() {
                for (axis, &x) in v.iter().enumerate() {
                    block.corner[k][axis][lane] = x;
                }
            }
            block.triangle[lane] = t.triangle;
        }
        block
    }

    /// The corners of lane `lane`'s triangle, world millimetres.
    #[inline(always)]
    pub fn corners(&self, lane: usize) -> (Vec3, Vec3, Vec3) {
        let c = |k: usize| Vec3::from_array(std::array::from_fn(|a| self.corner[k][a][lane]));
        (c(0), c(1), c(2))
    }

    /// The corners relative to `origin`, rounded as the single-triangle test rounds `corner −
    /// origin`; shared by every ray from that origin.
    #[inline(always)]
    pub fn relative_to(&self, origin: [f32; 3]) -> Corners {
        std::array::from_fn(|k| {
            std::array::from_fn(|a| Lanes::from_array(self.corner[k][a]) - Lanes::splat(origin[a]))
        })
    }
}

/// Blocks a leaf of `count` triangles takes.
#[inline(always)]
pub(crate) fn blocks_of(count: u32) -> usize {
    (count as usize).div_ceil(LANES)
}

/// The lanes of block `j` of a leaf of `count` triangles that hold its triangles.
#[inline(always)]
pub(crate) fn lane_mask(count: u32, j: usize) -> u32 {
    let left = count as usize - LANES * j;
    if left >= LANES {
        (1 << LANES) - 1
    } else {
        (1 << left) - 1
    }
}

/// Splits a leaf's triangles into blocks, appending them to `blocks`; returns the first block's
/// index.
pub(crate) fn push_leaf(tris: &[BvhTriangle], blocks: &mut Vec<TriBlock>) -> u32 {
    let first = blocks.len() as u32;
    blocks.extend(tris.chunks(LANES).map(TriBlock::new));
    first
}

/// A ray direction's axis permutation and shear in the paper's form (Woop, Benthin and Wald
/// 2013): the indices pick a block's corner vectors, the shear scales them.
#[derive(Clone, Copy, Debug)]
pub(crate) struct LaneShear {
    /// `[kx, ky, kz]`, each below 3.
    k: [u32; 3],
    /// `[Sx, Sy, Sz]`.
    s: [f32; 3],
}

/// Which lanes of a block a ray hits within its range, and where (garbage in the other lanes).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Hits {
    /// Bit `lane` set for a hit.
    pub mask: u32,
    /// Ray parameters.
    pub t: Lanes,
    /// Barycentric weights of the second corners.
    pub u: Lanes,
    /// Barycentric weights of the third corners.
    pub v: Lanes,
}

impl LaneShear {
    /// A ray that is never tested (fills unused slots).
    pub const PLACEHOLDER: LaneShear = LaneShear {
        k: [0, 1, 2],
        s: [0.0; 3],
    };

    /// Prepares the direction `dir` (not zero, finite), as [`super::triangle::RayShear::new`]
    /// does.
    pub fn new(dir: Vec3) -> LaneShear {
        let (k, s) = permutation(dir);
        LaneShear {
            k: k.map(|k| k as u32),
            s,
        }
    }

    /// The permutation and shear as bits, for tests that compare two ways of preparing a ray.
    #[cfg(test)]
    pub fn bits(&self) -> [u32; 6] {
        let [kx, ky, kz] = self.k;
        let [sx, sy, sz] = self.s.map(f32::to_bits);
        [kx, ky, kz, sx, sy, sz]
    }

    /// The shear of four directions at once (lane `l` of `dir[axis]`, each finite and not
    /// zero), with their inverse `1 / dir` (which holds `Sz`): lane for lane what [`Self::new`]
    /// and `Vec3::recip` compute, bit for bit, with one vector division where they take four.
    #[inline(always)]
    pub fn new4(dir: [f32x4; 3]) -> ([LaneShear; 4], [f32x4; 3]) {
        let inv = dir.map(|x| f32x4::ONE / x);
        let a = dir.map(f32x4::abs);
        // kz: the dimension where the direction is largest (the first on ties), as `permutation`.
        let x_largest = a[0].simd_ge(a[1]) & a[0].simd_ge(a[2]);
        let y_largest = a[1].simd_ge(a[2]);
        let pick = |v: [f32x4; 3]| x_largest.select(v[0], y_largest.select(v[1], v[2]));
        let d_kz = pick(dir);
        let d_kx = pick([dir[1], dir[2], dir[0]]);
        let d_ky = pick([dir[2], dir[0], dir[1]]);
        // kx and ky swap where the direction points down kz, keeping the winding.
        let down = d_kz.simd_lt(f32x4::ZERO);
        let (d_kx, d_ky) = (down.select(d_ky, d_kx), down.select(d_kx, d_ky));
        let sx = (d_kx / d_kz).to_array();
        let sy = (d_ky / d_kz).to_array();
        let sz = pick(inv).to_array();
        let (x_largest, y_largest) = (x_largest.to_bitmask(), y_largest.to_bitmask());
        let down = down.to_bitmask();
        let shears = std::array::from_fn(|l| {
            let bit = |m: u32| m >> l & 1 != 0;
            let kz = if bit(x_largest) {
                0
            } else if bit(y_largest) {
                1
            } else {
                2
            };
            let (kx, ky) = [(1, 2), (2, 0), (0, 1)][kz as usize];
            let (kx, ky) = if bit(down) { (ky, kx) } else { (kx, ky) };
            LaneShear {
                k: [kx, ky, kz],
                s: [sx[l], sy[l], sz[l]],
            }
        });
        (shears, inv)
    }

    /// The watertight test of the ray against the `valid` lanes of a block with corners `c`
    /// relative to the ray's origin, accepting `t` in `(t_min, t_max]`: lane for lane the
    /// arithmetic of [`super::triangle::RayShear::intersect`], so the same hits with the same
    /// `t`, `u` and `v` (a zero may differ in sign where an edge function is exactly zero).
    #[inline(always)]
    pub fn hits(&self, c: &Corners, valid: u32, t_min: f32, t_max: f32) -> Hits {
        let [kx, ky, kz] = self.k.map(|k| k as usize);
        let [sx, sy, sz] = self.s.map(Lanes::splat);
        // The row form's zero entries add exact zeros, so these are its coordinates.
        let shear = |p: &[Lanes; 3]| (p[kx] - sx * p[kz], p[ky] - sy * p[kz], sz * p[kz]);
        let (ax, ay, az) = shear(&c[0]);
        let (bx, by, bz) = shear(&c[1]);
        let (cx, cy, cz) = shear(&c[2]);
        let mut e_u = cx * by - cy * bx;
        let mut e_v = ax * cy - ay * cx;
        let mut e_w = bx * ay - by * ax;
        let zero = Lanes::ZERO;
        let on_edge = (e_u.simd_eq(zero) | e_v.simd_eq(zero) | e_w.simd_eq(zero)).to_bitmask();
        if on_edge & valid != 0 {
            [e_u, e_v, e_w] =
                edges_in_f64(on_edge & valid, [ax, ay, bx, by, cx, cy], [e_u, e_v, e_w]);
        }
        let negative = e_u.simd_lt(zero) | e_v.simd_lt(zero) | e_w.simd_lt(zero);
        let positive = e_u.simd_gt(zero) | e_v.simd_gt(zero) | e_w.simd_gt(zero);
        let det = e_u + e_v + e_w;
        let t_scaled = e_u * az + e_v * bz + e_w * cz;
        let lo = Lanes::splat(t_min) * det;
        let hi = Lanes::splat(t_max) * det;
        // Compare t·det against the range without dividing (sign-aware, as the scalar test).
        let out_of_range = det.simd_gt(zero).select(
            t_scaled.simd_le(lo) | t_scaled.simd_gt(hi),
            t_scaled.simd_ge(lo) | t_scaled.simd_lt(hi),
        );
        let miss = (negative & positive) | det.simd_eq(zero) | out_of_range;
        let inv_det = Lanes::ONE / det;
        Hits {
            mask: !miss.to_bitmask() & valid,
            t: t_scaled * inv_det,
            u: e_v * inv_det,
            v: e_w * inv_det,
        }
    }

    /// Improves `best` with the ray's hits among the `valid` lanes of a block (corners `c`
    /// relative to the origin, source triangles `triangle`) with `t_min < t ≤ best.t`, by the
    /// closest-hit tie rule.
    #[inline(always)]
    pub(super) fn offer(
        &self,
        c: &Corners,
        triangle: &[u32; LANES],
        valid: u32,
        t_min: f32,
        best: &mut BestHit,
    ) {
        let hits = self.hits(c, valid, t_min, best.t);
        let mut mask = hits.mask;
        if mask != 0 {
            let (t, u, v) = (hits.t.to_array(), hits.u.to_array(), hits.v.to_array());
            while mask != 0 {
                let lane = mask.trailing_zeros() as usize;
                mask &= mask - 1;
                best.offer(triangle[lane], t[lane], u[lane], v[lane]);
            }
        }
    }
}

/// The edge functions of the lanes in `lanes` redone in f64 from the sheared f32 coordinates
/// (`[ax, ay, bx, by, cx, cy]`), as the scalar test redoes them where one is exactly zero.
#[cold]
#[inline(never)]
fn edges_in_f64(lanes: u32, sheared: [Lanes; 6], e: [Lanes; 3]) -> [Lanes; 3] {
    let [ax, ay, bx, by, cx, cy] = sheared.map(|x| x.to_array().map(f64::from));
    let mut e = e.map(|x| x.to_array());
    let mut m = lanes;
    while m != 0 {
        let l = m.trailing_zeros() as usize;
        m &= m - 1;
        e[0][l] = (cx[l] * by[l] - cy[l] * bx[l]) as f32;
        e[1][l] = (ax[l] * cy[l] - ay[l] * cx[l]) as f32;
        e[2][l] = (bx[l] * ay[l] - by[l] * ax[l]) as f32;
    }
    e.map(Lanes::from_array)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::raycast::triangle::WatertightRay;

    fn triangle(index: u32, [a, b, c]: [Vec3; 3]) -> BvhTriangle {
        BvhTriangle {
            v0: a.to_array(),
            triangle: index,
            v1: b.to_array(),
            pad1: 0,
            v2: c.to_array(),
            pad2: 0,
        }
    }

    /// Tests `tris` (one to eight) as a block and one by one with the scalar test: the same
    /// lanes hit, with the same `t` bit for bit and the same `u`, `v` (zeros of either sign
    /// compare equal). Returns the hits.
    fn check(origin: Vec3, dir: Vec3, tris: &[[Vec3; 3]], t_min: f32, t_max: f32) -> usize {
        let block_tris: Vec<BvhTriangle> = (0..).zip(tris).map(|(i, &t)| triangle(i, t)).collect();
        let block = TriBlock::new(&block_tris);
        let valid = lane_mask(tris.len() as u32, 0);
        let hits =
            LaneShear::new(dir).hits(&block.relative_to(origin.to_array()), valid, t_min, t_max);
        let ray = WatertightRay::new(origin, dir);
        let (t, u, v) = (hits.t.to_array(), hits.u.to_array(), hits.v.to_array());
        for (lane, &[a, b, c]) in tris.iter().enumerate() {
            let want = ray.intersect(a, b, c, t_min, t_max);
            let got = hits.mask & (1 << lane) != 0;
            assert_eq!(
                got,
                want.is_some(),
                "lane {lane} of {tris:?}, range {t_min} {t_max}"
            );
            if let Some(w) = want {
                assert_eq!(t[lane].to_bits(), w.t.to_bits(), "t of {:?}", tris[lane]);
                assert_eq!((u[lane], v[lane]), (w.u, w.v), "u, v of {:?}", tris[lane]);
            }
        }
        assert_eq!(hits.mask & !valid, 0, "lanes past the leaf never hit");
        hits.mask.count_ones() as usize
    }

    /// The block test decides every lane as the scalar watertight test does: on random rays and
    /// triangles in blocks of one to eight, both windings, degenerate triangles, hits at the
    /// range's ends, shared edges and vertices (the f64 redo), and axis-aligned rays.
    #[test]
    fn block_lanes_equal_the_scalar_test() {
        let mut next = crate::raycast::xorshift_unit(0x9e37_79b9);
        let mut hits = 0;
        for i in 0..20_000 {
            let origin = Vec3::new(next(), next(), next()) * 10.0;
            // Every dominant axis and sign.
            let mut d = [next(), next(), next()];
            d[i % 3] += if i % 2 == 0 { 2.0 } else { -2.0 };
            let dir = Vec3::from_array(d);
            let centre = origin + dir * (1.0 + 4.0 * next().abs());
            let mut corner = || centre + Vec3::new(next(), next(), next()) * 0.8;
            let tri = [corner(), corner(), corner()];
            let other = [corner(), corner(), corner()];
            let third = [corner(), corner(), corner()];
            let t_min = if i % 3 == 0 { 2.0 * next().abs() } else { 0.0 };
            let t_max = if i % 5 == 0 { 3.0 * next().abs() } else { 1e4 };
            let set = [
                tri,
                [tri[0], tri[2], tri[1]],
                [tri[0], tri[1], (tri[0] + tri[1]) * 0.5],
                other,
                [other[1], other[0], other[2]],
                third,
                [tri[0], other[1], third[2]],
                [third[2], third[1], third[0]],
            ];
            hits += check(origin, dir, &set[..1 + i % LANES], t_min, t_max);
        }
        assert!(hits > 5_000, "{hits} hits: the random cases must hit often");
        // Through a shared edge and a shared vertex (edge functions exactly zero), at the range's
        // ends, along each axis: a unit square's two triangles at distance 5.
        for axis in 0..3 {
            let place = |p: [f32; 3]| {
                let mut q = [0.0; 3];
                q[(axis + 1) % 3] = p[0];
                q[(axis + 2) % 3] = p[1];
                q[axis] = p[2];
                Vec3::from_array(q)
            };
            let (sw, se) = (place([-1.0, -1.0, 5.0]), place([1.0, -1.0, 5.0]));
            let (ne, nw) = (place([1.0, 1.0, 5.0]), place([-1.0, 1.0, 5.0]));
            let square = [[sw, se, ne], [sw, ne, nw], [sw, nw, ne], [se, sw, ne]];
            for origin in [[0.0, 0.0], [0.5, 0.5], [-1.0, -1.0], [1.0, 0.0]] {
                let origin = place([origin[0], origin[1], 0.0]);
                for sign in [1.0, -1.0] {
                    let dir = place([0.0, 0.0, sign]);
                    for (t_min, t_max) in [(0.0, 1e4), (0.0, 5.0), (5.0, 1e4), (4.0, 4.5)] {
                        check(origin, dir, &square, t_min, t_max);
                        check(origin, dir, &square[..2], t_min, t_max);
                    }
                }
            }
        }
        // An edge function that rounds to zero in f32 but is negative in f64 (the origin just
        // outside edge bc): only the f64 redo finds the miss; its mirror image hits either way.
        let (b, c) = (
            Vec3::new(1.0, 3.0, 5.0),
            Vec3::new(-0.333_333_34, -1.0, 5.0),
        );
        let near_edge = [
            [Vec3::new(-1.0, 1.0, 5.0), b, c],
            [Vec3::new(1.0, -1.0, 5.0), b, c],
        ];
        assert_eq!(check(Vec3::ZERO, Vec3::Z, &near_edge, 0.0, 1e4), 1);
        assert_eq!(check(Vec3::ZERO, Vec3::Z, &near_edge[..1], 0.0, 1e4), 0);
    }

    /// A leaf's blocks hold its triangles in order, padding past its end is masked, and the
    /// lane masks count the leaf's triangles.
    #[test]
    fn leaves_split_into_blocks_in_order() {
        assert_eq!(
            (blocks_of(1), blocks_of(8), blocks_of(9), blocks_of(16)),
            (1, 1, 2, 2)
        );
        assert_eq!(
            [
                lane_mask(3, 0),
                lane_mask(8, 0),
                lane_mask(10, 0),
                lane_mask(10, 1)
            ],
            [0b111, 0xff, 0xff, 0b11]
        );
        let tris: Vec<BvhTriangle> = (0..10)
            .map(|i| {
                let x = i as f32;
                triangle(
                    10 + i,
                    [
                        Vec3::new(x, 0.0, 1.0),
                        Vec3::new(x, 1.0, 2.0),
                        Vec3::new(x, 2.0, 3.0),
                    ],
                )
            })
            .collect();
        let mut blocks = vec![TriBlock::new(&tris[..1])];
        assert_eq!(push_leaf(&tris, &mut blocks), 1);
        assert_eq!(blocks.len(), 3);
        for (i, t) in tris.iter().enumerate() {
            let block = &blocks[1 + i / LANES];
            let (a, b, c) = block.corners(i % LANES);
            assert_eq!([a, b, c].map(|v| v.to_array()), [t.v0, t.v1, t.v2]);
            assert_eq!(block.triangle[i % LANES], t.triangle);
        }
        // The padding repeats the leaf's block's first triangle.
        assert_eq!(blocks[2].triangle, [18, 19, 18, 18, 18, 18, 18, 18]);
    }
}
