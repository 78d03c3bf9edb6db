//! Closest hits of a whole frame of rays from one eye, found in one walk of the wide tree.
//!
//! A single ray's descent costs about 45 cycles a node, half of it mispredicted branches: which
//! children the ray enters, and in which order, changes from node to node (`docs/benchmarks.md`,
//! sessions 17–19). A frame's rays share their origin, so [`Bvh::intersect_batch`] walks the tree
//! once, carrying the list of rays that enter each box. A node's test then runs over its list in
//! a loop whose branches do not depend on the rays: every ray's four entry parameters are written
//! to the four children's lists and the list lengths advance by the entered bits. A leaf's
//! corners are made relative to the eye once for its whole list.
//!
//! The answers are [`Bvh::intersect_range`]'s bit for bit. Each ray sees the same slab and
//! triangle arithmetic; a box is skipped only when the ray misses it or enters it beyond its best
//! hit so far (widened by `1 + 2γ₃` like the far ends, so rounding never skips the box of the
//! closest hit); and the closest-hit tie rule (lowest source triangle) does not depend on the
//! order in which leaves are visited.

use glam::Vec3;
use wide::f32x4;

use super::block::{LaneShear, blocks_of, lane_mask};
use super::wide::{BoxesFrom, WIDTH, WideNode, box_distance_squared4};
use super::wide_traverse::{BestHit, Pending as WalkPending, SMALL_STACK};
use super::{Bvh, GAMMA3, Hit, PreparedRay};

/// Rays in a box's list at or below which each goes on alone (the single-ray walk) rather than
/// in lists: near the leaves a list holds one or two rays, and its bookkeeping (a stack entry,
/// a filter pass, four list slots) then costs more than the mispredicted branches it saves.
/// The tracker's 32×32 fast path on the bench's trachea poses, one thread, ms a call
/// (`fast_path_32`, one binary with the threshold read from a variable, session 22): always in
/// lists 0.290; 1 ray 0.263; 2 rays 0.253, 0.255; **3 rays 0.251, 0.255**; 4 rays 0.254, 0.257;
/// 6 rays 0.254. Single rays from the eye's cut measured 0.377–0.383 before this walk.
const ALONE_MAX: usize = 3;

/// Most rays one walk takes: list positions are `u32`, and a walk's lists hold at most four
/// entries a ray for each box on its path (at most 32 cut nodes and 21 wide levels). Larger
/// batches go one ray at a time.
const MAX_BATCH: usize = 1 << 24;

/// A ray waiting in a box's list: its index in the batch and its entry parameter into the box.
#[derive(Clone, Copy, Debug)]
struct Entry {
    ray: u32,
    t_enter: f32,
}

impl Entry {
    const ZERO: Entry = Entry {
        ray: 0,
        t_enter: 0.0,
    };
}

/// A box waiting on the walk's stack: a node (`count == 0`) or a leaf's triangles, the list of
/// rays that enter it (`arena[start .. start + len]`), and the arena's top when its siblings'
/// lists were written (what may be freed once it is popped).
#[derive(Clone, Copy, Debug)]
struct Pending {
    child: u32,
    count: u32,
    start: u32,
    len: u32,
    group_end: u32,
    /// Leaves and lone walks the walk had done when the box was pushed: while it has done no
    /// more, no ray's best hit has moved, so the list needs no filtering.
    stamp: u64,
}

/// What a node test reads of a ray and what a hit updates, in one 32-byte record (two a cache
/// line) so that a list's rays cost one line each.
#[derive(Clone, Copy, Debug)]
struct RayState {
    inv_dir: [f32; 3],
    t_min: f32,
    best: BestHit,
}

/// Rays from one eye and the buffers [`Bvh::intersect_batch`] walks them with. Reused from frame
/// to frame, it allocates only while it grows to the largest frame it has seen.
#[derive(Clone, Debug, Default)]
pub struct RayBatch {
    origin: Vec3,
    rays: Vec<RayState>,
    /// Each ray's watertight shear; `None` for a ray that never hits.
    shear: Vec<Option<LaneShear>>,
    /// The boxes' ray lists, stacked as the walk goes down.
    arena: Vec<Entry>,
    stack: Vec<Pending>,
    /// Leaves and lone walks the current walk has done: only they move a ray's best hit.
    stamp: u64,
}

impl RayBatch {
    /// An empty batch.
    pub fn new() -> RayBatch {
        RayBatch::default()
    }

    /// Empties the batch for rays from `origin` (world millimetres).
    pub fn reset(&mut self, origin: Vec3) {
        self.origin = origin;
        self.rays.clear();
        self.shear.clear();
    }

    /// Adds the ray `origin + t·dir` with `t_min < t ≤ t_max`, as [`Bvh::intersect_range`] takes
    /// it; a zero or non-finite direction (or origin) never hits. Returns the ray's index.
    pub fn push(&mut self, dir: Vec3, t_min: f32, t_max: f32) -> usize {
        // Only the parts of a `PreparedRay` that the walks use.
        if !PreparedRay::accepts(self.origin, dir) {
            return self.push_state([0.0; 3], t_min, t_max, None);
        }
        self.push_state(
            dir.recip().to_array(),
            t_min,
            t_max,
            Some(LaneShear::new(dir)),
        )
    }

    /// Adds a ray already prepared: its inverse direction, clip range and shear (what
    /// [`Self::push`] computes from an accepted direction).
    pub(crate) fn push_prepared(
        &mut self,
        inv_dir: [f32; 3],
        t_min: f32,
        t_max: f32,
        shear: LaneShear,
    ) -> usize {
        self.push_state(inv_dir, t_min, t_max, Some(shear))
    }

    /// The eye the batch holds rays from.
    pub(crate) fn origin(&self) -> Vec3 {
        self.origin
    }

    /// Adds a ray that never hits (a pixel without a ray), keeping indices aligned with pixels.
    pub fn push_none(&mut self) -> usize {
        self.push_state([0.0; 3], 0.0, 0.0, None)
    }

    fn push_state(
        &mut self,
        inv_dir: [f32; 3],
        t_min: f32,
        t_max: f32,
        shear: Option<LaneShear>,
    ) -> usize {
        self.rays.push(RayState {
            inv_dir,
            t_min,
            best: BestHit::none(t_max),
        });
        self.shear.push(shear);
        self.shear.len() - 1
    }

    /// Rays in the batch.
    pub fn len(&self) -> usize {
        self.rays.len()
    }

    /// Whether the batch holds no rays.
    pub fn is_empty(&self) -> bool {
        self.rays.is_empty()
    }

    /// Ray `i`'s closest hit after [`Bvh::intersect_batch`] (`None` before it, for no hit, or for
    /// an index out of range).
    pub fn hit(&self, i: usize) -> Option<Hit> {
        self.rays.get(i)?.best.hit()
    }
}

impl Bvh {
    /// The closest hit of every ray of `batch` (read them with [`RayBatch::hit`]): the answers of
    /// [`Bvh::intersect_range`] bit for bit, in one walk of the tree from the eye's cut.
    pub fn intersect_batch(&self, batch: &mut RayBatch) {
        let cut = self.eye_cut(batch.origin);
        let o = batch.origin.to_array();
        let Some(cut_nodes) = cut.packed().filter(|_| batch.len() <= MAX_BATCH) else {
            // An eye the cut cannot serve (or too many rays): one ray at a time from the root.
            for (state, shear) in batch.rays.iter_mut().zip(&batch.shear) {
                if let Some(shear) = shear {
                    self.walk_from_root(o, state.inv_dir, shear, state.t_min, &mut state.best);
                }
            }
            return;
        };
        // The first list: every ray that can hit.
        batch.arena.clear();
        for (r, shear) in batch.shear.iter().enumerate() {
            if shear.is_some() {
                batch.arena.push(Entry {
                    ray: r as u32,
                    t_enter: batch.rays[r].t_min,
                });
            }
        }
        let all = batch.arena.len();
        batch.stack.clear();
        batch.stamp = 0;
        // The cut is nearest first; expanded last to first, its first box ends on top.
        let mut top = all;
        for node in cut_nodes.iter().rev() {
            top = expand(batch, node, 0, all, top, o, false);
        }
        let widen = 1.0 + 2.0 * GAMMA3;
        // The cut is usable, so the tree fits the small stack.
        let mut walk_stack = [WalkPending::ZERO; SMALL_STACK];
        while let Some(item) = batch.stack.pop() {
            // Lists above this item's group belong to boxes already done.
            let top = item.group_end as usize;
            let (start, mut len) = (item.start as usize, item.len as usize);
            if item.stamp != batch.stamp {
                // Keep the rays that may still reach the box before their best hit (widened as
                // the far ends are, so rounding never drops the box of the closest hit). A list
                // is written with those rays only, so this has work only after hits moved.
                len = 0;
                for k in start..start + item.len as usize {
                    let e = batch.arena[k];
                    let best = batch.rays[e.ray as usize].best.t;
                    batch.arena[start + len] = e;
                    len += usize::from(e.t_enter <= best.max(best * widen));
                }
                if len == 0 {
                    continue;
                }
            }
            if item.count > 0 {
                batch.stamp += 1;
                let first = item.child as usize;
                let blocks = &self.wide.blocks[first..first + blocks_of(item.count)];
                for (j, block) in blocks.iter().enumerate() {
                    // The corners relative to the eye, rounded as the single-ray test rounds them.
                    let corners = block.relative_to(o);
                    let valid = lane_mask(item.count, j);
                    for e in &batch.arena[start..start + len] {
                        let r = e.ray as usize;
                        let (Some(shear), state) = (&batch.shear[r], &mut batch.rays[r]) else {
                            continue;
                        };
                        shear.offer(
                            &corners,
                            &block.triangle,
                            valid,
                            state.t_min,
                            &mut state.best,
                        );
                    }
                }
            } else if len <= ALONE_MAX {
                batch.stamp += 1;
                for k in start..start + len {
                    let r = batch.arena[k].ray as usize;
                    let (Some(shear), state) = (&batch.shear[r], &mut batch.rays[r]) else {
                        continue;
                    };
                    self.walk_wide(
                        o,
                        state.inv_dir,
                        shear,
                        state.t_min,
                        &mut state.best,
                        &mut walk_stack,
                        0,
                        item.child,
                        0,
                    );
                }
            } else {
                let node = &self.wide.nodes[item.child as usize];
                expand(batch, node, start, len, top, o, true);
            }
        }
    }
}

/// Tests the rays `arena[start .. start + len]` against the four children of `node`, writes each
/// entered child's list above `top` and pushes the children: with `sorted`, the box nearest the
/// eye on top; otherwise lane 0 on top (the cut's own order). Returns the arena's new top.
fn expand(
    batch: &mut RayBatch,
    node: &WideNode,
    start: usize,
    len: usize,
    top: usize,
    origin: [f32; 3],
    sorted: bool,
) -> usize {
    let group_end = top + WIDTH * len;
    if batch.arena.len() < group_end {
        batch.arena.resize(group_end, Entry::ZERO);
    }
    let mut count = [0usize; WIDTH];
    // The boxes relative to the eye once for the whole list, as each ray's test would round them.
    let boxes = BoxesFrom::new(node, &origin.map(f32x4::splat));
    for k in start..start + len {
        let r = batch.arena[k].ray;
        let state = &batch.rays[r as usize];
        let inv_dir = state.inv_dir.map(f32x4::splat);
        let (near4, mask) = boxes.enter4(&inv_dir, f32x4::splat(state.t_min), state.best.t);
        let near = near4.to_array();
        // Every lane is written; only an entered one advances its list.
        for lane in 0..WIDTH {
            batch.arena[top + lane * len + count[lane]] = Entry {
                ray: r,
                t_enter: near[lane],
            };
            count[lane] += ((mask >> lane) & 1) as usize;
        }
    }
    // One order for every ray: the eye's distance to each box. Ordering by each list's nearest
    // entry took a per-ray min and measured 9 % slower (0.310 against 0.282 ms a 32×32 call).
    let nearest = box_distance_squared4(node, origin);
    let mut order = [0usize, 1, 2, 3];
    if sorted {
        // Nearest first, ties in lane order (insertion over four lanes).
        for i in 1..WIDTH {
            let lane = order[i];
            let mut j = i;
            while j > 0 && nearest[order[j - 1]] > nearest[lane] {
                order[j] = order[j - 1];
                j -= 1;
            }
            order[j] = lane;
        }
    }
    // Farthest pushed first, so the nearest pops first.
    for &lane in order.iter().rev() {
        if count[lane] > 0 {
            batch.stack.push(Pending {
                child: node.child[lane],
                count: node.count[lane],
                start: (top + lane * len) as u32,
                len: count[lane] as u32,
                group_end: group_end as u32,
                stamp: batch.stamp,
            });
        }
    }
    group_end
}

#[cfg(test)]
mod tests {
    use glam::{Mat3, Quat};

    use super::*;
    use crate::raycast::PrimaryView;

    /// Everything the walk reads of ray `i`, as bits.
    fn ray_bits(batch: &RayBatch, i: usize) -> ([u32; 5], Option<[u32; 6]>) {
        let r = &batch.rays[i];
        let [x, y, z] = r.inv_dir.map(f32::to_bits);
        let state = [x, y, z, r.t_min.to_bits(), r.best.t.to_bits()];
        (state, batch.shear[i].map(|s| s.bits()))
    }

    /// Four rays at a time are prepared exactly as one at a time: random directions, exact axes
    /// and ties between components (kz's tie rule), rays behind the camera, NaN and infinite
    /// components, rotations that make world components exactly zero, counts that do not fill
    /// the last four, and a non-finite eye.
    #[test]
    fn rays_prepared_four_at_a_time_equal_one_at_a_time() {
        let mut next = crate::raycast::xorshift_unit(0x1234_5679);
        let mut dirs: Vec<Vec3> = (0..997)
            .map(|_| Vec3::new(next(), next(), next().abs() + 0.05).normalize())
            .collect();
        let s = std::f32::consts::FRAC_1_SQRT_2;
        dirs.extend([
            Vec3::Z,
            Vec3::new(s, 0.0, s),
            Vec3::new(-s, 0.0, s),
            Vec3::new(0.0, -s, s),
            Vec3::new(1.0, 1.0, 1.0).normalize(),
            Vec3::new(-1.0, 1.0, 1.0).normalize(),
            Vec3::new(0.0, 0.0, -1.0),
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(0.3, 0.2, f32::NAN),
            Vec3::new(f32::INFINITY, 0.2, 0.5),
            Vec3::new(0.1, f32::NAN, 0.5),
            Vec3::ZERO,
        ]);
        let rotations = [
            Mat3::IDENTITY,
            Mat3::from_quat(Quat::from_rotation_y(std::f32::consts::FRAC_PI_2)),
            Mat3::from_quat(Quat::from_rotation_x(-std::f32::consts::FRAC_PI_2)),
            Mat3::from_quat(Quat::from_euler(glam::EulerRot::XYZ, 0.3, -1.1, 2.5)),
        ];
        let eyes = [Vec3::new(1.0, -2.0, 3.0), Vec3::new(f32::NAN, 0.0, 0.0)];
        let (mut one, mut four) = (RayBatch::new(), RayBatch::new());
        for (rotation, eye) in rotations
            .iter()
            .flat_map(|r| eyes.iter().map(move |e| (r, e)))
        {
            let view = PrimaryView {
                origin_mm: *eye,
                world_from_camera: *rotation,
                near_mm: 0.1,
                far_mm: 250.0,
            };
            for n in [dirs.len(), 6, 3, 0] {
                one.reset(*eye);
                four.reset(*eye);
                for &d in &dirs[..n] {
                    view.push_ray(&mut one, d);
                }
                assert_eq!(view.push_rays(&mut four, &dirs[..n]), 0);
                assert_eq!(four.len(), n);
                for (i, d) in dirs[..n].iter().enumerate() {
                    assert_eq!(ray_bits(&four, i), ray_bits(&one, i), "ray {i} {d:?}");
                }
            }
        }
    }
}
