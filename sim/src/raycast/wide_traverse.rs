//! Ray traversal of the 4-wide hierarchy: closest hit (single ray and shared-origin packets) and
//! any hit. Every query returns exactly what the binary tree's traversal returns: the leaves and
//! the triangle test are the same, the box tests are as conservative, and the closest-hit tie
//! rule (lowest source triangle index) does not depend on the visiting order.

use glam::Vec3;

use wide::f32x4;

use super::block::{LaneShear, blocks_of, lane_mask};
use super::wide::{
    RayLanes, WIDE_STACK, WIDTH, WideNode, box_distance_squared4, enter4, entered, slab4,
};
use super::{Bvh, Hit, PACKET_SIZE, PreparedRay};

/// The lanes of `mask`, sorted by `key` ascending (stable: lower lanes first on ties); returns
/// them and how many there are.
#[inline(always)]
fn sorted_lanes(mask: u32, key: impl Fn(usize) -> (u32, f32)) -> ([usize; WIDTH], usize) {
    let mut lanes = [0usize; WIDTH];
    let mut n = 0;
    let mut bits = mask;
    while bits != 0 {
        let i = bits.trailing_zeros() as usize;
        bits &= bits - 1;
        // Insertion: shift the larger keys right.
        let (ki, ti) = key(i);
        let mut j = n;
        while j > 0 {
            let (kj, tj) = key(lanes[j - 1]);
            if kj > ki || (kj == ki && tj > ti) {
                lanes[j] = lanes[j - 1];
                j -= 1;
            } else {
                break;
            }
        }
        lanes[j] = i;
        n += 1;
    }
    (lanes, n)
}

/// Stack entries of the single-ray traversals that fit on the call stack (wide trees of up to 21
/// levels); deeper trees take a heap stack. Airway trees are far shallower: the grown airway of
/// `raycast::tests` collapses from 22 binary levels to 12 wide ones.
pub(super) const SMALL_STACK: usize = 64;

/// A child waiting on the single-ray stack: node index or first triangle, triangle count (0 for
/// a node) and the ray's entry parameter into its box.
#[derive(Clone, Copy, Debug)]
pub(super) struct Pending {
    child: u32,
    count: u32,
    t_enter: f32,
}

impl Pending {
    pub(super) const ZERO: Pending = Pending {
        child: 0,
        count: 0,
        t_enter: 0.0,
    };

    /// Lane `lane` of `node`, entered at `t_enter`.
    #[inline(always)]
    fn lane(node: &WideNode, lane: usize, t_enter: f32) -> Pending {
        Pending {
            child: node.child[lane],
            count: node.count[lane],
            t_enter,
        }
    }
}

/// A ray's closest hit so far as plain values (no triangle yet: `u32::MAX`), updated by selects
/// rather than branches.
#[derive(Clone, Copy, Debug)]
pub(super) struct BestHit {
    /// Ray parameter of the hit (the clip range's far end before any hit).
    pub t: f32,
    /// Source triangle, `u32::MAX` for none.
    pub triangle: u32,
    pub u: f32,
    pub v: f32,
}

impl BestHit {
    /// No hit yet, within `t ≤ t_max`.
    pub const fn none(t_max: f32) -> BestHit {
        BestHit {
            t: t_max,
            triangle: u32::MAX,
            u: 0.0,
            v: 0.0,
        }
    }

    /// Takes the hit of `triangle` at `t` when it is the closest so far: nearer, or as near and
    /// of a lower source index (the tie rule of every closest-hit query).
    #[inline(always)]
    pub fn offer(&mut self, triangle: u32, t: f32, u: f32, v: f32) {
        let take = (t < self.t) | ((t == self.t) & (triangle < self.triangle));
        self.t = if take { t } else { self.t };
        self.triangle = if take { triangle } else { self.triangle };
        self.u = if take { u } else { self.u };
        self.v = if take { v } else { self.v };
    }

    /// The hit, if there is one.
    pub fn hit(&self) -> Option<Hit> {
        (self.triangle != u32::MAX).then_some(Hit {
            t_mm: self.t,
            triangle: self.triangle,
            u: self.u,
            v: self.v,
        })
    }
}

impl Bvh {
    /// Closest hit of a prepared ray with `t_min < t ≤ t_max` on the wide tree.
    pub(super) fn intersect_wide(&self, ray: &PreparedRay, t_min: f32, t_max: f32) -> Option<Hit> {
        let mut best = BestHit::none(t_max);
        let (origin, inv_dir) = (ray.origin.to_array(), ray.inv_dir.to_array());
        self.walk_from_root(origin, inv_dir, &ray.lanes, t_min, &mut best);
        best.hit()
    }

    /// [`Self::walk_wide`] from the root: improves `best` with every hit of the ray from
    /// `origin` (inverse direction `inv_dir`, triangle shear `shear`) with `t_min < t ≤ best.t`.
    pub(super) fn walk_from_root(
        &self,
        origin: [f32; 3],
        inv_dir: [f32; 3],
        shear: &LaneShear,
        t_min: f32,
        best: &mut BestHit,
    ) {
        // A fixed array keeps the common case allocation-free; sizing it by the tree rather
        // than by `MAX_DEPTH` keeps its initialisation (a memset per ray) small.
        if self.wide.stack_need() <= SMALL_STACK {
            let mut stack = [Pending::ZERO; SMALL_STACK];
            self.walk_wide(origin, inv_dir, shear, t_min, best, &mut stack, 0, 0, 0);
        } else {
            let mut stack = vec![Pending::ZERO; self.wide.stack_need()];
            self.walk_wide(origin, inv_dir, shear, t_min, best, &mut stack, 0, 0, 0);
        }
    }

    /// [`Self::intersect_wide`] started from an eye's cut rather than the root (the ray's
    /// origin must be the cut's eye; `stack` holds the cut and the tree's depth).
    pub(super) fn intersect_wide_from(
        &self,
        cut: &[WideNode],
        ray: &PreparedRay,
        t_min: f32,
        t_max: f32,
        stack: &mut [Pending],
    ) -> Option<Hit> {
        self.intersect_wide_with(ray, t_min, t_max, stack, cut)
    }

    #[inline(always)]
    fn intersect_wide_with(
        &self,
        ray: &PreparedRay,
        t_min: f32,
        t_max: f32,
        stack: &mut [Pending],
        cut: &[WideNode],
    ) -> Option<Hit> {
        let lanes = RayLanes::new(ray.origin.to_array(), ray.inv_dir.to_array());
        let t_min4 = f32x4::splat(t_min);
        let mut sp = 0usize;
        let (mut child, mut count) = (0u32, 0u32);
        if !cut.is_empty() {
            // The cut's boxes are nearest first: pushed last to first, they pop in that order.
            for node in cut.iter().rev() {
                let (near4, mut mask) = enter4(node, &lanes, t_min4, t_max);
                let near = near4.to_array();
                while mask != 0 {
                    let i = (31 - mask.leading_zeros()) as usize;
                    mask &= !(1 << i);
                    stack[sp] = Pending::lane(node, i, near[i]);
                    sp += 1;
                }
            }
            if sp == 0 {
                return None;
            }
            sp -= 1;
            child = stack[sp].child;
            count = stack[sp].count;
        }
        let mut best = BestHit::none(t_max);
        let (origin, inv_dir) = (ray.origin.to_array(), ray.inv_dir.to_array());
        self.walk_wide(
            origin, inv_dir, &ray.lanes, t_min, &mut best, stack, sp, child, count,
        );
        best.hit()
    }

    /// The single-ray walk below one item of the wide tree (node `child` when `count == 0`, else
    /// a leaf's triangles), then below the `sp` items already on `stack`: improves `best` with
    /// every hit with `t_min < t ≤ best.t` (the closest-hit tie rule as elsewhere) of the ray
    /// from `origin` with inverse direction `inv_dir` and triangle shear `shear`.
    #[allow(
        clippy::too_many_arguments,
        reason = "the walk's whole state, passed in registers"
    )]
    #[inline(always)]
    pub(super) fn walk_wide(
        &self,
        origin: [f32; 3],
        inv_dir: [f32; 3],
        shear: &LaneShear,
        t_min: f32,
        best: &mut BestHit,
        stack: &mut [Pending],
        mut sp: usize,
        mut child: u32,
        mut count: u32,
    ) {
        let nodes = &self.wide.nodes;
        let lanes = RayLanes::new(origin, inv_dir);
        let t_min4 = f32x4::splat(t_min);
        loop {
            if count > 0 {
                let first = child as usize;
                let blocks = &self.wide.blocks[first..first + blocks_of(count)];
                for (j, block) in blocks.iter().enumerate() {
                    let corners = block.relative_to(origin);
                    shear.offer(&corners, &block.triangle, lane_mask(count, j), t_min, best);
                }
            } else {
                let node: &WideNode = &nodes[child as usize];
                let (near4, mask) = enter4(node, &lanes, t_min4, best.t);
                if mask != 0 {
                    let near = near4.to_array();
                    let i = mask.trailing_zeros() as usize;
                    let rest = mask & (mask - 1);
                    if rest == 0 {
                        child = node.child[i];
                        count = node.count[i];
                        continue;
                    }
                    let j = rest.trailing_zeros() as usize;
                    if rest & (rest - 1) == 0 {
                        // Two children, the common case in a tube: the nearer first, the other
                        // waits with its entry.
                        let (go, wait) = if near[j] < near[i] { (j, i) } else { (i, j) };
                        stack[sp] = Pending::lane(node, wait, near[wait]);
                        sp += 1;
                        child = node.child[go];
                        count = node.count[go];
                        continue;
                    }
                    let (order, n) = sorted_lanes(mask, |k| (0, near[k]));
                    // Nearest first; the others wait, farthest deepest, with their entries.
                    for &k in order[1..n].iter().rev() {
                        stack[sp] = Pending::lane(node, k, near[k]);
                        sp += 1;
                    }
                    child = node.child[order[0]];
                    count = node.count[order[0]];
                    continue;
                }
            }
            // Pop the next child the ray may still reach before the best hit.
            loop {
                if sp == 0 {
                    return;
                }
                sp -= 1;
                let next = stack[sp];
                if next.t_enter <= best.t {
                    child = next.child;
                    count = next.count;
                    break;
                }
            }
        }
    }

    /// [`Bvh::intersect_packet`] on the wide tree (for the parity tests and the bench's A/B:
    /// slower than the binary packet traversal on the adult airway).
    #[doc(hidden)]
    pub fn intersect_packet_wide(
        &self,
        origin: Vec3,
        dirs: &[Vec3],
        t_min: &[f32],
        t_max: &[f32],
        hits: &mut [Option<Hit>],
    ) {
        let n = dirs
            .len()
            .min(t_min.len())
            .min(t_max.len())
            .min(hits.len())
            .min(PACKET_SIZE);
        let mut slot = [0usize; PACKET_SIZE];
        let mut inv = [[0f32; 3]; PACKET_SIZE];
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
                inv[m] = r.inv_dir.to_array();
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
        let o = origin.to_array();
        let reach = |best_t: &[f32; PACKET_SIZE]| {
            (0..m).fold(f32::NEG_INFINITY, |acc, k| acc.max(best_t[k] * length[k]))
        };
        let mut max_t = reach(&best_t);
        let nodes = &self.wide.nodes;

        // The current item: lane `lane` of node `parent` (a leaf or an internal node), or the
        // root when `parent == ROOT`; `first` is the first ray known to enter it.
        const ROOT: u32 = u32::MAX;
        let mut stack = [(0u32, 0u8, 0u8); WIDE_STACK];
        let mut sp = 0usize;
        let (mut parent, mut lane, mut first) = (ROOT, 0usize, 0usize);
        loop {
            let leaf = (parent != ROOT)
                .then(|| &nodes[parent as usize])
                .and_then(|p| {
                    (p.count[lane] > 0).then_some((
                        p,
                        p.child[lane] as usize,
                        p.count[lane] as usize,
                    ))
                });
            if let Some((p, start, count)) = leaf {
                for k in first..m {
                    // The first ray is known to enter; the others are checked before the tests.
                    if k != first {
                        let (near, far) = slab4(p, o, inv[k], lo[k], best_t[k]);
                        if entered(p, &near, &far) & (1 << lane) == 0 {
                            continue;
                        }
                    }
                    for (triangle, a, b, c) in self.wide.leaf_triangles(start as u32, count as u32)
                    {
                        if let Some(h) = prepared[k].tri.intersect(a, b, c, lo[k], best_t[k])
                            && (h.t < best_t[k] || best[k].is_none_or(|(i, _, _)| triangle < i))
                        {
                            best_t[k] = h.t;
                            best[k] = Some((triangle, h.u, h.v));
                        }
                    }
                }
                max_t = reach(&best_t);
            } else {
                let index = if parent == ROOT {
                    0
                } else {
                    nodes[parent as usize].child[lane]
                };
                let node = &nodes[index as usize];
                let d2 = box_distance_squared4(node, o);
                let bound = max_t * max_t;
                let mut remaining = 0u32;
                for (i, &d) in d2.iter().enumerate() {
                    remaining |= u32::from(d <= bound) << i;
                }
                // Each child's first entering ray (rays that missed the parent miss it too).
                let mut hit_k = [0u32; WIDTH];
                let mut hit_t = [0f32; WIDTH];
                let mut hit = 0u32;
                let mut k = first;
                while remaining != 0 && k < m {
                    let (near, far) = slab4(node, o, inv[k], lo[k], best_t[k]);
                    let mut e = entered(node, &near, &far) & remaining;
                    hit |= e;
                    remaining &= !e;
                    while e != 0 {
                        let i = e.trailing_zeros() as usize;
                        e &= e - 1;
                        hit_k[i] = k as u32;
                        hit_t[i] = near[i];
                    }
                    k += 1;
                }
                if hit != 0 {
                    // Nearest first, judged by the lowest-indexed entering ray.
                    let (lanes, n) = sorted_lanes(hit, |i| (hit_k[i], hit_t[i]));
                    for &i in lanes[1..n].iter().rev() {
                        stack[sp] = (index, i as u8, hit_k[i] as u8);
                        sp += 1;
                    }
                    parent = index;
                    lane = lanes[0];
                    first = hit_k[lane] as usize;
                    continue;
                }
            }
            // Pop the next child some ray may still reach before its best hit.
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
                let (p_index, l, k0) = stack[sp];
                let p = &nodes[p_index as usize];
                let l = usize::from(l);
                let d2 = box_distance_squared4(p, o);
                if d2[l] > max_t * max_t {
                    continue;
                }
                let found = (usize::from(k0)..m).find(|&k| {
                    let (near, far) = slab4(p, o, inv[k], lo[k], best_t[k]);
                    entered(p, &near, &far) & (1 << l) != 0
                });
                if let Some(k) = found {
                    parent = p_index;
                    lane = l;
                    first = k;
                    break;
                }
            }
        }
    }

    /// Visits every triangle hit with `t` in `(t_min, t_max)` (in traversal order) until `visit`
    /// returns true; returns whether it did.
    pub(super) fn any_hit(
        &self,
        ray: &PreparedRay,
        t_min: f32,
        t_max: f32,
        visit: impl FnMut(f32) -> bool,
    ) -> bool {
        if self.wide.stack_need() <= SMALL_STACK {
            let mut stack = [(0u32, 0u32); SMALL_STACK];
            self.any_hit_with(ray, t_min, t_max, visit, &mut stack)
        } else {
            let mut stack = vec![(0u32, 0u32); self.wide.stack_need()];
            self.any_hit_with(ray, t_min, t_max, visit, &mut stack)
        }
    }

    #[inline(always)]
    fn any_hit_with(
        &self,
        ray: &PreparedRay,
        t_min: f32,
        t_max: f32,
        mut visit: impl FnMut(f32) -> bool,
        stack: &mut [(u32, u32)],
    ) -> bool {
        let nodes = &self.wide.nodes;
        let lanes = RayLanes::new(ray.origin.to_array(), ray.inv_dir.to_array());
        let t_min4 = f32x4::splat(t_min);
        stack[0] = (0, 0);
        let mut sp = 1usize;
        while sp > 0 {
            sp -= 1;
            let (child, count) = stack[sp];
            if count > 0 {
                for (_, a, b, c) in self.wide.leaf_triangles(child, count) {
                    if let Some(h) = ray.tri.intersect(a, b, c, t_min, t_max)
                        && visit(h.t)
                    {
                        return true;
                    }
                }
                continue;
            }
            let node = &nodes[child as usize];
            let (_, mut mask) = enter4(node, &lanes, t_min4, t_max);
            while mask != 0 {
                let i = mask.trailing_zeros() as usize;
                mask &= mask - 1;
                stack[sp] = (node.child[i], node.count[i]);
                sp += 1;
            }
        }
        false
    }
}
