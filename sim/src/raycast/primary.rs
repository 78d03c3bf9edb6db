//! Primary visibility: a whole frame of rays from one eye, found by rasterising the BVH's leaves
//! into a grid of the camera's pixel rays instead of walking the tree once per ray.
//!
//! The pixels are binned by their pinhole coordinates `(x/z, y/z)` in the camera frame. A
//! straight line in space stays straight there whatever the lens's distortion, so a triangle's
//! projected box and edge lines pick every pixel whose ray can reach it. The tree is walked once
//! per frame, nearer child first, and a node is skipped when its projected box misses the grid
//! or lies behind every pixel's current hit there (an occlusion test over the pixels themselves
//! for a small box, over blocks of cells for a larger one, after Greene, Kass and Miller's
//! hierarchical z-buffer, 1993). Each candidate pixel then runs exactly the ray caster's
//! watertight test, with the same range and the same tie rule. The candidates are a
//! superset of the triangles its ray can hit (every bound is widened past the f32 rounding), so
//! each pixel's result equals [`Bvh::intersect_range`] bit for bit, and the traversal order
//! cannot show through.
//!
//! Pixels whose rays lie too far from the optical axis for the grid ([`MIN_GRID_Z`]) are cast one
//! by one with [`Bvh::intersect_range`].

use glam::{Mat3, Vec3};
use rayon::prelude::*;
use wide::f32x4;

use super::block::LaneShear;
use super::triangle::RayShear;
use super::{Bvh, BvhNode, EyeCut, Hit, RayBatch, STACK};

/// Unit rays with a smaller camera-frame z (more than ≈ 75° off axis) stay out of the grid: their
/// pinhole coordinates grow without bound towards 90°, which would stretch the grid. They are
/// cast one by one.
pub const MIN_GRID_Z: f32 = 0.25;

/// Vertical strips of the grid per thread of the rayon pool that builds it; each strip is
/// rasterised on its own, in parallel. Every strip walks the top of the tree again, so fewer is
/// less work, but three a thread, handed out costliest first, keep the threads equally busy
/// (on 2 threads 6 strips beat 4 and 8; `docs/benchmarks.md`, "Session 20"). The hits do not
/// depend on the count.
const STRIPS_PER_THREAD: usize = 3;

/// Side of a z-test block, in cells.
const BLOCK: usize = 8;

/// A node whose projected box covers more blocks than this is entered without the z test (it is
/// near the eye, and such nodes are rarely hidden).
const MAX_TEST_BLOCKS: usize = 64;

/// A node whose projected box covers at most this many cells is tested against each pixel's
/// hit rather than the blocks'.
const MAX_TEST_CELLS: usize = 64;

/// Most grid cells; a finer grid would cost more memory than it saves.
const MAX_CELLS: usize = 1 << 22;

/// [`PrimaryGrid::pixel_slot`] of a pixel outside the grid.
const NO_SLOT: u32 = u32::MAX;

/// Pixels per task when the hits are gathered from strip order into pixel order.
const GATHER_CHUNK: usize = 4096;

/// Where a frame's rays start and where they may hit: the eye, the camera's orientation and the
/// camera-z clip planes.
#[derive(Clone, Copy, Debug)]
pub struct PrimaryView {
    /// The eye (every ray's origin), world millimetres.
    pub origin_mm: Vec3,
    /// The camera's orientation: maps camera-frame rays to the world.
    pub world_from_camera: Mat3,
    /// Nearest camera z a hit may have, mm (> 0).
    pub near_mm: f32,
    /// Farthest camera z a hit may have, mm.
    pub far_mm: f32,
}

impl PrimaryView {
    /// One pixel's unit camera ray `d` as the single-ray queries take it: the world direction
    /// and the clip range in ray parameter. `None` where the pixel sees nothing (a NaN or
    /// non-positive z).
    #[inline]
    fn ray(&self, d: Vec3) -> Option<(Vec3, f32, f32)> {
        if !usable(d) {
            return None;
        }
        let inv_z = 1.0 / d.z;
        Some((
            self.world_from_camera * d,
            self.near_mm * inv_z,
            self.far_mm * inv_z,
        ))
    }

    /// The closest hit of one pixel's unit camera ray `d` between the clip planes, by a single
    /// ray: what [`Bvh::primary_hits`] must equal. `None` where the pixel sees nothing.
    #[inline]
    pub fn cast(&self, bvh: &Bvh, d: Vec3) -> Option<Hit> {
        let (dir, t_min, t_max) = self.ray(d)?;
        bvh.intersect_range(self.origin_mm, dir, t_min, t_max)
    }

    /// Adds one pixel's unit camera ray `d` to `batch` (reset to this eye) with the clip range
    /// [`Self::cast`] gives it, so that [`Bvh::intersect_batch`] finds the same hit; a pixel
    /// that sees nothing gets a ray that never hits. Returns the ray's index.
    #[inline]
    pub fn push_ray(&self, batch: &mut RayBatch, d: Vec3) -> usize {
        match self.ray(d) {
            Some((dir, t_min, t_max)) => batch.push(dir, t_min, t_max),
            None => batch.push_none(),
        }
    }

    /// [`Self::push_ray`] for each of `dirs` in order, preparing four rays at a time (the
    /// divisions of four rays in one vector instruction): the same rays bit for bit. Returns the
    /// index of the first.
    pub fn push_rays(&self, batch: &mut RayBatch, dirs: &[Vec3]) -> usize {
        let first = batch.len();
        let m = self.world_from_camera;
        let columns = [m.x_axis, m.y_axis, m.z_axis].map(|c| c.to_array().map(f32x4::splat));
        let (near, far) = (f32x4::splat(self.near_mm), f32x4::splat(self.far_mm));
        // The batch's eye, as `RayBatch::push` checks it.
        let origin_ok = batch.origin().is_finite();
        let mut quads = dirs.chunks_exact(4);
        for quad in &mut quads {
            let d: [f32x4; 3] =
                std::array::from_fn(|a| f32x4::from_array(std::array::from_fn(|l| quad[l][a])));
            // `Mat3 * Vec3` as glam evaluates it: x column, then y, then z.
            let dir: [f32x4; 3] = std::array::from_fn(|a| {
                columns[0][a] * d[0] + columns[1][a] * d[1] + columns[2][a] * d[2]
            });
            let inv_z = f32x4::ONE / d[2];
            let (t_min, t_max) = ((near * inv_z).to_array(), (far * inv_z).to_array());
            // What `usable` and `PreparedRay::accepts` ask of each lane; the others go one by one.
            let zero = f32x4::ZERO;
            let finite = dir[0].is_finite() & dir[1].is_finite() & dir[2].is_finite();
            let not_zero = dir[0].simd_ne(zero) | dir[1].simd_ne(zero) | dir[2].simd_ne(zero);
            let ready = (d[2].simd_gt(zero) & finite & not_zero).to_bitmask();
            let (shears, inv) = LaneShear::new4(dir);
            let inv = inv.map(|x| x.to_array());
            for (l, (&d, shear)) in quad.iter().zip(shears).enumerate() {
                if origin_ok && ready >> l & 1 != 0 {
                    let inv_dir = [inv[0][l], inv[1][l], inv[2][l]];
                    batch.push_prepared(inv_dir, t_min[l], t_max[l], shear);
                } else {
                    self.push_ray(batch, d);
                }
            }
        }
        for &d in quads.remainder() {
            self.push_ray(batch, d);
        }
        first
    }

    /// [`Self::cast`] through `cut`, the tree's cut around this eye
    /// ([`Bvh::eye_cut`]`(self.origin_mm)`): the same hit bit for bit, for frames that cast many
    /// single rays.
    #[inline]
    pub fn cast_from(&self, bvh: &Bvh, cut: &mut EyeCut, d: Vec3) -> Option<Hit> {
        debug_assert_eq!(cut.origin(), self.origin_mm, "the cut is of another eye");
        let (dir, t_min, t_max) = self.ray(d)?;
        bvh.intersect_from_eye(cut, dir, t_min, t_max)
    }
}

/// A camera's pixel rays binned for [`Bvh::primary_hits`]: built once per camera (resolution and
/// lens), reused for every pose.
#[derive(Clone, Debug)]
pub struct PrimaryGrid {
    /// Every pixel's unit camera ray, row-major.
    dirs_camera: Vec<Vec3>,
    /// Pinhole x of the grid's left edge and y of its top edge.
    x0: f32,
    y0: f32,
    /// Cells per unit of pinhole coordinate.
    inv_cell: f32,
    rows: usize,
    strips: Vec<Strip>,
    /// Pixel `i`'s slot in strip order ([`NO_SLOT`]: the pixel is not in the grid).
    pixel_slot: Vec<u32>,
    /// Slot `s`'s unit camera ray.
    slot_dir: Vec<Vec3>,
    /// `1 / z` of slot `s`'s ray, as the single-ray path computes it (a pose's clip range in
    /// ray parameter is then one product a slot).
    slot_inv_z: Vec<f32>,
    /// Slot `s`'s pinhole coordinates `(x/z, y/z)`.
    slot_xn: Vec<f32>,
    slot_yn: Vec<f32>,
    /// Pixels with a ray but outside the grid: cast one by one.
    loose: Vec<u32>,
}

/// Grid columns `col0..col0 + cols`, whose cells (row-major within the strip) hold slots
/// `cell_start[k]..cell_start[k + 1]` for local cell `k`.
#[derive(Clone, Debug)]
struct Strip {
    col0: usize,
    cols: usize,
    /// `rows·cols + 1` slot offsets (global slot indices).
    cell_start: Vec<u32>,
    rows: usize,
    block_cols: usize,
    block_rows: usize,
}

impl Strip {
    fn slot_range(&self) -> std::ops::Range<usize> {
        let first = self.cell_start.first().copied().unwrap_or(0) as usize;
        let last = self.cell_start.last().copied().unwrap_or(0) as usize;
        first..last
    }
}

/// Whether a pixel's unit camera ray can see anything: the ray caster's rule (a NaN or
/// non-positive z sees nothing).
fn usable(d: Vec3) -> bool {
    !(d.z.is_nan() || d.z <= 0.0)
}

/// The median of `values` (0 when empty); sorts them.
fn median(values: &mut [f32]) -> f32 {
    if values.is_empty() {
        return 0.0;
    }
    values.sort_unstable_by(f32::total_cmp);
    values[values.len() / 2]
}

impl PrimaryGrid {
    /// Bins a camera's unit pixel rays (`width` per row, camera frame; a zero, NaN or backward
    /// ray means the pixel sees nothing) into strips sized for the current rayon pool.
    pub fn new(dirs_camera: &[Vec3], width: usize) -> PrimaryGrid {
        let width = width.max(1);
        let pinholes: Vec<Option<(f32, f32)>> = dirs_camera
            .iter()
            .map(|&d| (d.z >= MIN_GRID_Z && d.is_finite()).then(|| (d.x / d.z, d.y / d.z)))
            .collect();
        let loose: Vec<u32> = (0..dirs_camera.len() as u32)
            .filter(|&i| pinholes[i as usize].is_none() && usable(dirs_camera[i as usize]))
            .collect();
        let (mut x_min, mut x_max, mut y_min, mut y_max) = (f32::MAX, f32::MIN, f32::MAX, f32::MIN);
        for &(x, y) in pinholes.iter().flatten() {
            x_min = x_min.min(x);
            x_max = x_max.max(x);
            y_min = y_min.min(y);
            y_max = y_max.max(y);
        }
        // Cell side: the median spacing of neighbouring pixels, so that a cell holds about one
        // pixel where they are densest.
        let mut dx = Vec::new();
        let mut dy = Vec::new();
        for (i, &p) in pinholes.iter().enumerate() {
            let Some((x, y)) = p else { continue };
            if (i + 1) % width != 0
                && let Some(&Some((x1, _))) = pinholes.get(i + 1)
            {
                dx.push((x1 - x).abs());
            }
            if let Some(&Some((_, y1))) = pinholes.get(i + width) {
                dy.push((y1 - y).abs());
            }
        }
        let spacing = median(&mut dx).min(median(&mut dy));
        let mut cell = if spacing.is_finite() && spacing > 0.0 {
            spacing
        } else {
            1.0
        };
        if x_min > x_max {
            (x_min, x_max, y_min, y_max) = (0.0, 0.0, 0.0, 0.0);
        }
        let dims = |cell: f32| {
            (
                ((x_max - x_min) / cell) as usize + 1,
                ((y_max - y_min) / cell) as usize + 1,
            )
        };
        while dims(cell).0.saturating_mul(dims(cell).1) > MAX_CELLS {
            cell *= 1.5;
        }
        let (cols, rows) = dims(cell);
        let inv_cell = 1.0 / cell;
        let (x0, y0) = (x_min, y_min);
        let cell_of = |x: f32, y: f32| -> (usize, usize) {
            let c = (((x - x0) * inv_cell) as usize).min(cols - 1);
            let r = (((y - y0) * inv_cell) as usize).min(rows - 1);
            (c, r)
        };

        // Strips of about equal pixel counts.
        let strips = STRIPS_PER_THREAD * rayon::current_num_threads().max(1);
        let mut per_col = vec![0usize; cols];
        for &(x, y) in pinholes.iter().flatten() {
            per_col[cell_of(x, y).0] += 1;
        }
        let total: usize = per_col.iter().sum();
        let mut bounds = vec![0usize];
        let mut seen = 0;
        for (c, &n) in per_col.iter().enumerate() {
            seen += n;
            let next = bounds.len();
            if next < strips && seen * strips >= next * total && c + 1 < cols {
                bounds.push(c + 1);
            }
        }
        bounds.push(cols);
        bounds.dedup();

        // Counting sort of the pixels into strip order: strip by strip, cells row-major.
        let mut strip_of_col = vec![0usize; cols];
        let mut strip_base = Vec::new();
        let mut base = 0;
        for (s, pair) in bounds.windows(2).enumerate() {
            strip_of_col[pair[0]..pair[1]].fill(s);
            strip_base.push(base);
            base += rows * (pair[1] - pair[0]);
        }
        let order_of = |c: usize, r: usize| {
            let s = strip_of_col[c];
            let (col0, col1) = (bounds[s], bounds[s + 1]);
            strip_base[s] + r * (col1 - col0) + (c - col0)
        };
        let mut start = vec![0u32; base + 1];
        for &(x, y) in pinholes.iter().flatten() {
            let (c, r) = cell_of(x, y);
            start[order_of(c, r) + 1] += 1;
        }
        for k in 0..base {
            start[k + 1] += start[k];
        }
        let mut fill: Vec<u32> = start[..base].to_vec();
        let mut pixel_slot = vec![NO_SLOT; dirs_camera.len()];
        let mut slot_dir = vec![Vec3::ZERO; total];
        let mut slot_xn = vec![0f32; total];
        let mut slot_yn = vec![0f32; total];
        for (i, (&p, &d)) in pinholes.iter().zip(dirs_camera).enumerate() {
            let Some((x, y)) = p else { continue };
            let (c, r) = cell_of(x, y);
            let k = order_of(c, r);
            let s = fill[k] as usize;
            fill[k] += 1;
            pixel_slot[i] = s as u32;
            slot_dir[s] = d;
            slot_xn[s] = x;
            slot_yn[s] = y;
        }
        let strips = bounds
            .windows(2)
            .enumerate()
            .map(|(s, pair)| {
                let strip_cols = pair[1] - pair[0];
                let first = strip_base[s];
                Strip {
                    col0: pair[0],
                    cols: strip_cols,
                    cell_start: start[first..=first + rows * strip_cols].to_vec(),
                    rows,
                    block_cols: strip_cols.div_ceil(BLOCK),
                    block_rows: rows.div_ceil(BLOCK),
                }
            })
            .collect();
        PrimaryGrid {
            dirs_camera: dirs_camera.to_vec(),
            x0,
            y0,
            inv_cell,
            rows,
            strips,
            pixel_slot,
            slot_inv_z: slot_dir.iter().map(|d| 1.0 / d.z).collect(),
            slot_dir,
            slot_xn,
            slot_yn,
            loose,
        }
    }

    /// Pixels in the frame (the length [`Bvh::primary_hits`] fills).
    pub fn pixel_count(&self) -> usize {
        self.dirs_camera.len()
    }

    /// Strips the frame is rasterised in (three per thread of the pool that built the grid,
    /// fewer when the grid has fewer columns).
    pub fn strip_count(&self) -> usize {
        self.strips.len()
    }

    /// Pixels with a ray that is cast one by one (more than [`MIN_GRID_Z`] off axis).
    pub fn loose_count(&self) -> usize {
        self.loose.len()
    }

    /// Column and row range of the cells a pinhole box `[x_lo, x_hi] × [y_lo, y_hi]` overlaps
    /// within `strip`; `None` when it overlaps none. Consistent with the binning: a slot whose
    /// coordinates lie in the box lies in a returned cell (the same monotone rounding).
    #[inline(always)]
    fn cell_range(
        &self,
        strip: &Strip,
        [x_lo, x_hi, y_lo, y_hi]: [f32; 4],
    ) -> Option<(usize, usize, usize, usize)> {
        let fx_lo = (x_lo - self.x0) * self.inv_cell;
        let fx_hi = (x_hi - self.x0) * self.inv_cell;
        let fy_lo = (y_lo - self.y0) * self.inv_cell;
        let fy_hi = (y_hi - self.y0) * self.inv_cell;
        // NaN bounds fail every comparison and so are treated as covering everything below.
        if fx_hi < 0.0 || fy_hi < 0.0 {
            return None;
        }
        let col_end = strip.col0 + strip.cols;
        let c_lo = if fx_lo > 0.0 { fx_lo as usize } else { 0 };
        let c_hi = if fx_hi < col_end as f32 {
            fx_hi as usize
        } else {
            col_end - 1
        };
        let r_lo = if fy_lo > 0.0 { fy_lo as usize } else { 0 };
        let r_hi = if fy_hi < self.rows as f32 {
            fy_hi as usize
        } else {
            self.rows - 1
        };
        let c_lo = c_lo.max(strip.col0);
        if c_lo > c_hi || r_lo > r_hi || c_lo >= col_end {
            return None;
        }
        Some((c_lo - strip.col0, c_hi - strip.col0, r_lo, r_hi))
    }
}

/// What the frame's rays share, with the bounds the culling tests use.
struct Frustum {
    eye: PrimaryView,
    camera_from_world: Mat3,
    /// `|camera_from_world|`, element-wise: maps a box's half extents.
    abs_camera_from_world: Mat3,
    /// Points nearer than this (camera z) cannot be hit; a little inside the near plane.
    z_clip: f32,
    /// Points farther than this cannot be hit.
    z_far: f32,
    /// Bound on the absolute rounding of a camera-frame coordinate, mm.
    eps_mm: f32,
}

/// Relative slack on pinhole coordinates and on camera z, far above f32 rounding.
const REL: f32 = 1e-5;

/// A camera-frame box, centre and half extents.
#[derive(Clone, Copy)]
struct CamBox {
    centre: Vec3,
    half: Vec3,
}

impl Frustum {
    #[inline(always)]
    fn cam_box(&self, node: &BvhNode) -> CamBox {
        let lo = Vec3::from_array(node.min);
        let hi = Vec3::from_array(node.max);
        CamBox {
            centre: self.camera_from_world * ((lo + hi) * 0.5 - self.eye.origin_mm),
            half: self.abs_camera_from_world * ((hi - lo) * 0.5),
        }
    }

    /// The pinhole box of camera-frame points with `z ∈ [z_lo, z_hi]` (`z_lo > 0`) and the
    /// given x and y ranges, widened for rounding.
    #[inline(always)]
    fn pinhole_box(&self, x: [f32; 2], y: [f32; 2], z_lo: f32, z_hi: f32) -> [f32; 4] {
        let lower = |v: f32| if v >= 0.0 { v / z_hi } else { v / z_lo };
        let upper = |v: f32| if v >= 0.0 { v / z_lo } else { v / z_hi };
        let (x_lo, x_hi, y_lo, y_hi) = (lower(x[0]), upper(x[1]), lower(y[0]), upper(y[1]));
        let m = REL * (1.0 + x_lo.abs().max(x_hi.abs()).max(y_lo.abs()).max(y_hi.abs()));
        [x_lo - m, x_hi + m, y_lo - m, y_hi + m]
    }
}

/// One strip's per-frame state, in its slots' order.
struct StripState {
    /// The slots' rays, all from the eye: their shears, with corners taken relative to the eye.
    rays: Vec<RayShear>,
    t_min: Vec<f32>,
    best_t: Vec<f32>,
    /// Hit triangle (`u32::MAX`: none yet) and its barycentrics.
    best: Vec<(u32, f32, f32)>,
    /// Camera z of the best hit (∞: none yet).
    z: Vec<f32>,
    /// Farthest best hit per block (−∞ for a block without pixels), valid unless `dirty`.
    block_far: Vec<f32>,
    dirty: Vec<bool>,
}

impl Bvh {
    /// Closest hits of every pixel ray of `grid` seen from `view`: `hits[i]` gets exactly what
    /// `intersect_range(origin_mm, world_from_camera · d, near_mm / d.z, far_mm / d.z)` returns
    /// for pixel `i`'s unit camera ray `d` (and `None` where the pixel sees nothing). `hits`
    /// should hold [`PrimaryGrid::pixel_count`] entries; a shorter slice is filled ray by ray,
    /// extra entries are left alone. Parallel over the grid's strips; the result does not depend
    /// on the thread count.
    pub fn primary_hits(&self, grid: &PrimaryGrid, view: &PrimaryView, hits: &mut [Option<Hit>]) {
        let dirs_camera = &grid.dirs_camera;
        let n = dirs_camera.len().min(hits.len());
        let finite = view.origin_mm.is_finite()
            && view.world_from_camera.is_finite()
            && view.near_mm.is_finite()
            && view.far_mm.is_finite()
            && view.near_mm > 0.0;
        if !finite || n < dirs_camera.len() || self.nodes.is_empty() {
            // Nothing the grid's bounds can be trusted with: ray by ray is the definition.
            for (hit, &d) in hits[..n].iter_mut().zip(dirs_camera) {
                *hit = view.cast(self, d);
            }
            return;
        }
        let eye = *view;
        let camera_from_world = eye.world_from_camera.transpose();
        let abs = Mat3::from_cols(
            camera_from_world.x_axis.abs(),
            camera_from_world.y_axis.abs(),
            camera_from_world.z_axis.abs(),
        );
        let root = &self.nodes[0];
        let reach = (Vec3::from_array(root.min) - eye.origin_mm)
            .abs()
            .max((Vec3::from_array(root.max) - eye.origin_mm).abs())
            .max_element();
        // Each camera-frame coordinate is a few f32 operations on values up to `reach`.
        let eps_mm = 1e-4 + 8.0 * f32::EPSILON * reach;
        let frustum = Frustum {
            eye,
            camera_from_world,
            abs_camera_from_world: abs,
            z_clip: eye.near_mm * (1.0 - 1e-4) - eps_mm,
            z_far: eye.far_mm * (1.0 + 1e-4) + eps_mm,
            eps_mm,
        };
        // Each strip writes the hits of its own slots, in strip order...
        let mut slot_hits: Vec<Option<Hit>> = vec![None; grid.slot_dir.len()];
        let mut jobs: Vec<(usize, &Strip, &mut [Option<Hit>])> =
            Vec::with_capacity(grid.strips.len());
        let mut rest = slot_hits.as_mut_slice();
        for (index, strip) in grid.strips.iter().enumerate() {
            let (out, tail) = rest.split_at_mut(strip.slot_range().len());
            jobs.push((index, strip, out));
            rest = tail;
        }
        // ...and the strips are handed out from the middle outwards: the middle ones see the
        // distal lumens, with many small triangles, and cost up to 2.7 times the edge ones, so
        // with the costly ones first the threads finish within a short edge strip of each other.
        // The order changes no hit.
        let last = jobs.len().saturating_sub(1);
        jobs.sort_by_key(|&(index, ..)| (2 * index).abs_diff(last));
        jobs.into_iter().par_bridge().for_each(|(_, strip, out)| {
            let state = self.rasterise_strip(grid, strip, &frustum);
            for ((hit, &(triangle, u, v)), &t_mm) in
                out.iter_mut().zip(&state.best).zip(&state.best_t)
            {
                if triangle != u32::MAX {
                    *hit = Some(Hit {
                        t_mm,
                        triangle,
                        u,
                        v,
                    });
                }
            }
        });
        // ...then every pixel gathers its slot's hit, in parallel too.
        hits[..n]
            .par_chunks_mut(GATHER_CHUNK)
            .zip(grid.pixel_slot.par_chunks(GATHER_CHUNK))
            .for_each(|(hit_chunk, slot_chunk)| {
                for (hit, &slot) in hit_chunk.iter_mut().zip(slot_chunk) {
                    *hit = slot_hits.get(slot as usize).copied().flatten();
                }
            });
        if !grid.loose.is_empty() {
            let mut cut = self.eye_cut(eye.origin_mm);
            for &i in &grid.loose {
                hits[i as usize] = eye.cast_from(self, &mut cut, dirs_camera[i as usize]);
            }
        }
    }

    /// Rasterises the tree into one strip of the grid.
    fn rasterise_strip(&self, grid: &PrimaryGrid, strip: &Strip, view: &Frustum) -> StripState {
        let range = strip.slot_range();
        let dirs = &grid.slot_dir[range.clone()];
        let inv_z = &grid.slot_inv_z[range.clone()];
        let mut state = StripState {
            rays: dirs
                .iter()
                .map(|&d| RayShear::new(view.eye.world_from_camera * d))
                .collect(),
            t_min: inv_z.iter().map(|&i| view.eye.near_mm * i).collect(),
            best_t: inv_z.iter().map(|&i| view.eye.far_mm * i).collect(),
            best: vec![(u32::MAX, 0.0, 0.0); dirs.len()],
            z: vec![f32::INFINITY; dirs.len()],
            block_far: vec![f32::INFINITY; strip.block_cols * strip.block_rows],
            dirty: vec![true; strip.block_cols * strip.block_rows],
        };
        let first_slot = range.start;
        let nodes = &self.nodes;
        let mut stack: Vec<(u32, CamBox)> = Vec::with_capacity(STACK);
        stack.push((0, view.cam_box(&nodes[0])));
        while let Some((index, cam)) = stack.pop() {
            if !self.node_may_be_seen(grid, strip, view, &mut state, first_slot, cam) {
                continue;
            }
            let node = &nodes[index as usize];
            if node.count > 0 {
                let first = node.left_or_first as usize;
                for tri in &self.triangles[first..first + node.count as usize] {
                    rasterise_triangle(grid, strip, view, &mut state, first_slot, tri);
                }
                continue;
            }
            let l = node.left_or_first as usize;
            let (left, right) = (view.cam_box(&nodes[l]), view.cam_box(&nodes[l + 1]));
            // Nearer child on top of the stack, so that it fills the z test first.
            let left_first = super::box_distance_squared(&nodes[l], view.eye.origin_mm)
                <= super::box_distance_squared(&nodes[l + 1], view.eye.origin_mm);
            let (near, far) = if left_first {
                ((l, left), (l + 1, right))
            } else {
                ((l + 1, right), (l, left))
            };
            stack.push((far.0 as u32, far.1));
            stack.push((near.0 as u32, near.1));
        }
        state
    }

    /// False when no pixel of the strip can see anything inside the node's box: it lies outside
    /// the clip range, outside the strip's cells, or behind every hit found so far there.
    #[inline(always)]
    fn node_may_be_seen(
        &self,
        grid: &PrimaryGrid,
        strip: &Strip,
        view: &Frustum,
        state: &mut StripState,
        first_slot: usize,
        cam: CamBox,
    ) -> bool {
        let e = view.eps_mm;
        let lo = cam.centre - cam.half - Vec3::splat(e);
        let hi = cam.centre + cam.half + Vec3::splat(e);
        if hi.z < view.z_clip || lo.z > view.z_far {
            return false;
        }
        // Only the part in front of the clip plane can be hit: a box around the eye is bounded
        // by that part (which may still cover the whole grid).
        let z_near = lo.z.max(view.z_clip);
        if z_near <= 0.0 {
            return true;
        }
        let bounds = view.pinhole_box([lo.x, hi.x], [lo.y, hi.y], z_near, hi.z);
        let Some((c0, c1, r0, r1)) = grid.cell_range(strip, bounds) else {
            return false;
        };
        if (c1 - c0 + 1) * (r1 - r0 + 1) <= MAX_TEST_CELLS {
            // A small box: the pixels themselves, which a block's farthest hit (often a deep
            // lumen beside a near wall) would hide.
            let [x_lo, x_hi, y_lo, y_hi] = bounds;
            let (slot_xn, slot_yn) = (&grid.slot_xn[first_slot..], &grid.slot_yn[first_slot..]);
            for r in r0..=r1 {
                let row = r * strip.cols;
                let s0 = strip.cell_start[row + c0] as usize - first_slot;
                let s1 = strip.cell_start[row + c1 + 1] as usize - first_slot;
                for s in s0..s1 {
                    let (x, y) = (slot_xn[s], slot_yn[s]);
                    if x >= x_lo
                        && x <= x_hi
                        && y >= y_lo
                        && y <= y_hi
                        && state.z[s] * (1.0 + REL) >= z_near
                    {
                        return true;
                    }
                }
            }
            return false;
        }
        let (b_c0, b_c1, b_r0, b_r1) = (c0 / BLOCK, c1 / BLOCK, r0 / BLOCK, r1 / BLOCK);
        if (b_c1 - b_c0 + 1) * (b_r1 - b_r0 + 1) > MAX_TEST_BLOCKS {
            return true;
        }
        for b_r in b_r0..=b_r1 {
            for b_c in b_c0..=b_c1 {
                let far = block_far(strip, state, first_slot, b_c, b_r);
                if far * (1.0 + REL) >= z_near {
                    return true;
                }
            }
        }
        false
    }
}

/// The farthest best hit of block `(b_c, b_r)` (∞ while a pixel has none, −∞ without pixels).
#[inline]
fn block_far(
    strip: &Strip,
    state: &mut StripState,
    first_slot: usize,
    b_c: usize,
    b_r: usize,
) -> f32 {
    let b = b_r * strip.block_cols + b_c;
    if state.dirty[b] {
        let mut far = f32::NEG_INFINITY;
        let c0 = b_c * BLOCK;
        let c1 = (c0 + BLOCK).min(strip.cols);
        for r in b_r * BLOCK..(b_r * BLOCK + BLOCK).min(strip.rows) {
            let s0 = strip.cell_start[r * strip.cols + c0] as usize - first_slot;
            let s1 = strip.cell_start[r * strip.cols + c1] as usize - first_slot;
            for &z in &state.z[s0..s1] {
                far = far.max(z);
            }
        }
        state.block_far[b] = far;
        state.dirty[b] = false;
    }
    state.block_far[b]
}

/// A projected triangle's edge lines, `a·x + b·y + c ≥ limit` inside (oriented by its winding):
/// a cheaper first test than the watertight one, widened by a distance.
struct Edges {
    lines: [[f32; 4]; 3],
}

impl Edges {
    /// Lines that pass every finite point (for triangles across the clip plane).
    const ANY: Edges = Edges {
        lines: [[0.0, 0.0, 0.0, -1.0]; 3],
    };

    /// The edges of the pinhole triangle `q`, passing points within `slack` of it; `None` when it
    /// is too thin to orient (the box alone then decides).
    #[inline(always)]
    fn new(q: [(f32, f32); 3], slack: f32) -> Option<Edges> {
        let line = |(x0, y0): (f32, f32), (x1, y1): (f32, f32)| {
            let (ex, ey) = (x1 - x0, y1 - y0);
            // Inside is the left for a counter-clockwise triangle; `c` rounds by far less than
            // the slack (which is ≥ 1e-5 of the coordinates).
            [
                -ey,
                ex,
                ey * x0 - ex * y0,
                -slack * (ex * ex + ey * ey).sqrt(),
            ]
        };
        let mut lines = [line(q[0], q[1]), line(q[1], q[2]), line(q[2], q[0])];
        let area2 = lines[0][0] * q[2].0 + lines[0][1] * q[2].1 + lines[0][2];
        let perimeter = lines.iter().map(|l| -l[3]).sum::<f32>();
        // A NaN area (from a degenerate corner) also leaves the edges out.
        if area2.abs().partial_cmp(&(perimeter * slack)) != Some(std::cmp::Ordering::Greater) {
            return None;
        }
        if area2 < 0.0 {
            for l in &mut lines {
                l[0] = -l[0];
                l[1] = -l[1];
                l[2] = -l[2];
            }
        }
        Some(Edges { lines })
    }
}

/// Tests one triangle against every pixel of the strip whose ray may reach it.
#[inline(always)]
fn rasterise_triangle(
    grid: &PrimaryGrid,
    strip: &Strip,
    view: &Frustum,
    state: &mut StripState,
    first_slot: usize,
    tri: &super::BvhTriangle,
) {
    let (a, b, c) = super::corners(tri);
    // Relative to the eye once, for the projection and for every pixel's ray test.
    let o = view.eye.origin_mm;
    let (a, b, c) = (a - o, b - o, c - o);
    let m = view.camera_from_world;
    let p = [m * a, m * b, m * c];
    let e = view.eps_mm;
    let z_lo = p[0].z.min(p[1].z).min(p[2].z) - e;
    let z_hi = p[0].z.max(p[1].z).max(p[2].z) + e;
    if z_hi < view.z_clip || z_lo > view.z_far {
        return;
    }
    let (bounds, edges) = if z_lo > view.z_clip {
        let q = p.map(|v| (v.x / v.z, v.y / v.z));
        let x = [
            q[0].0.min(q[1].0).min(q[2].0),
            q[0].0.max(q[1].0).max(q[2].0),
        ];
        let y = [
            q[0].1.min(q[1].1).min(q[2].1),
            q[0].1.max(q[1].1).max(q[2].1),
        ];
        // A corner may be off by `e` in each coordinate: its pinhole point by ≤ e(1 + |n|)/z.
        let spread = x[0].abs().max(x[1].abs()).max(y[0].abs()).max(y[1].abs());
        let m = e * (1.0 + spread) / z_lo + REL * (1.0 + spread);
        (
            [x[0] - m, x[1] + m, y[0] - m, y[1] + m],
            Edges::new(q, 2.0 * m),
        )
    } else {
        // Across the clip plane: the part that can be hit lies at z ≥ z_clip, inside the
        // corners there and the edges' crossings of the plane.
        let zc = view.z_clip;
        let mut x = [f32::MAX, f32::MIN];
        let mut y = [f32::MAX, f32::MIN];
        let mut add = |q: Vec3, z: f32| {
            let (qx, qy) = (q.x / z, q.y / z);
            x = [x[0].min(qx), x[1].max(qx)];
            y = [y[0].min(qy), y[1].max(qy)];
        };
        for k in 0..3 {
            let (q0, q1) = (p[k], p[(k + 1) % 3]);
            if q0.z >= zc {
                add(q0, q0.z);
            }
            if (q0.z < zc) != (q1.z < zc) {
                let s = (zc - q0.z) / (q1.z - q0.z);
                add(q0 + (q1 - q0) * s, zc);
            }
        }
        if x[0] > x[1] {
            return;
        }
        let spread = x[0].abs().max(x[1].abs()).max(y[0].abs()).max(y[1].abs());
        // The crossings carry the rounding of an interpolation too: a wider margin.
        let m = 4.0 * e * (1.0 + spread) / zc + 1e-3 * (1.0 + spread);
        ([x[0] - m, x[1] + m, y[0] - m, y[1] + m], None)
    };
    let Some((c0, c1, r0, r1)) = grid.cell_range(strip, bounds) else {
        return;
    };
    let [bx0, bx1, by0, by1] = bounds;
    let box_lo = [f32x4::splat(bx0), f32x4::splat(by0)];
    let box_hi = [f32x4::splat(bx1), f32x4::splat(by1)];
    let floor = f32x4::splat(z_lo.max(0.0) * (1.0 - REL));
    let lines = edges
        .unwrap_or(Edges::ANY)
        .lines
        .map(|l| l.map(f32x4::splat));
    // The strip's slots, indexed from its first.
    let slots = strip.slot_range();
    let (slot_xn, slot_yn) = (&grid.slot_xn[slots.clone()], &grid.slot_yn[slots.clone()]);
    let slot_dir = &grid.slot_dir[slots];

    for r in r0..=r1 {
        let row = r * strip.cols;
        let s0 = strip.cell_start[row + c0] as usize - first_slot;
        let s1 = strip.cell_start[row + c1 + 1] as usize - first_slot;
        let mut touched = false;
        let mut s = s0;
        while s < s1 {
            let lanes = (s1 - s).min(4);
            // Whole groups of four load as one; the run's last group is padded.
            let load = |values: &[f32], pad: f32| -> f32x4 {
                match <[f32; 4]>::try_from(&values[s..s + lanes]) {
                    Ok(four) => f32x4::from(four),
                    Err(_) => f32x4::from(std::array::from_fn::<f32, 4, _>(|k| {
                        if k < lanes { values[s + k] } else { pad }
                    })),
                }
            };
            let (x, y, zs) = (
                load(slot_xn, f32::NAN),
                load(slot_yn, f32::NAN),
                load(&state.z, 0.0),
            );
            // NaN padding fails every comparison.
            let mut inside = x.simd_ge(box_lo[0])
                & x.simd_le(box_hi[0])
                & y.simd_ge(box_lo[1])
                & y.simd_le(box_hi[1])
                // Nearer than the whole triangle already: it cannot win.
                & zs.simd_ge(floor);
            for line in &lines {
                inside &= (line[0] * x + line[1] * y + line[2]).simd_ge(line[3]);
            }
            let mut mask = inside.to_bitmask();
            while mask != 0 {
                let k = s + mask.trailing_zeros() as usize;
                mask &= mask - 1;
                let best_t = state.best_t[k];
                if let Some(h) = state.rays[k].intersect(a, b, c, state.t_min[k], best_t) {
                    let best = state.best[k].0;
                    if h.t < best_t || best == u32::MAX || tri.triangle < best {
                        state.best_t[k] = h.t;
                        state.best[k] = (tri.triangle, h.u, h.v);
                        state.z[k] = h.t * slot_dir[k].z;
                        touched = true;
                    }
                }
            }
            s += lanes;
        }
        if touched {
            // Which cells of the run changed is not tracked: every block it spans is redone.
            let b_row = (r / BLOCK) * strip.block_cols;
            state.dirty[b_row + c0 / BLOCK..=b_row + c1 / BLOCK].fill(true);
        }
    }
}
