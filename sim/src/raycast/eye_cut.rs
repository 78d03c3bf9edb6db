//! The part of the wide tree that every ray from one eye shares, worked out once per frame.
//!
//! A ray that starts inside a box enters it whatever its direction, so the tests of the boxes
//! around the eye come out the same for every ray of a frame. [`EyeCut`] walks those boxes once
//! and keeps their other children (the *cut*: the first boxes below the root that do not hold the
//! eye, and the leaves that do), packed four to a [`WideNode`], nearest first. A ray then starts
//! with a few predictable vector tests over that small array instead of a descent from the root,
//! and reuses the cut's stack, so it pays no stack initialisation either. On the adult airway the
//! cut of an eye in the trachea has 13–28 children (4–7 packed nodes).
//!
//! The answer is the root traversal's bit for bit. Every leaf the root traversal can reach is a
//! cut leaf or lies in a cut box; each cut box gets the slab test it would get there; skipping the
//! tests of the boxes around the eye can only enter more; and the closest-hit tie rule (lowest
//! source triangle) does not depend on the order the leaves are visited in.

use glam::Vec3;

use super::wide::{WIDTH, WideNode};
use super::wide_traverse::{Pending, SMALL_STACK};
use super::{Bvh, Hit, PreparedRay};

/// Packed nodes an [`EyeCut`] holds: 128 children. An eye inside more boxes than that leaves the
/// cut unusable and its rays start from the root (with the same answers).
const CUT_NODES: usize = 32;

/// Children a cut holds at most.
const CUT_CHILDREN: usize = CUT_NODES * WIDTH;

/// The children just below the boxes that hold one eye, for [`Bvh::intersect_from_eye`], and
/// the traversal stack its rays reuse. Made by [`Bvh::eye_cut`] once per frame; 6.4 KiB, on
/// the caller's stack.
#[derive(Clone, Debug)]
pub struct EyeCut {
    origin: Vec3,
    /// Packed cut children, nearest box first; `len` nodes in use, unused lanes empty.
    nodes: [WideNode; CUT_NODES],
    len: usize,
    /// False when the eye is not finite, the tree is too deep for the stack, or the cut did not
    /// fit: rays start from the root.
    usable: bool,
    /// The cut's children and a descent's siblings, for one ray at a time.
    stack: [Pending; SMALL_STACK + CUT_CHILDREN],
}

impl EyeCut {
    /// The eye the cut was made for.
    pub fn origin(&self) -> Vec3 {
        self.origin
    }

    /// Whether rays start from the cut (otherwise from the root, with the same answers).
    pub fn is_usable(&self) -> bool {
        self.usable
    }

    /// The packed cut, nearest box first, when rays can start from it.
    pub(super) fn packed(&self) -> Option<&[WideNode]> {
        self.usable.then(|| &self.nodes[..self.len])
    }

    /// Children in the cut (0 when it is not usable).
    pub fn children(&self) -> usize {
        self.nodes[..self.len]
            .iter()
            .map(|n| n.lo[0].iter().zip(&n.hi[0]).filter(|(l, h)| l <= h).count())
            .sum()
    }
}

/// One cut child before packing: its parent node and lane, and its box's squared distance
/// from the eye (the packing order).
#[derive(Clone, Copy)]
struct Item {
    node: u32,
    lane: u8,
    distance_squared: f32,
}

impl Bvh {
    /// The cut of the wide tree around `origin` (see [`EyeCut`]); allocation-free.
    pub fn eye_cut(&self, origin: Vec3) -> EyeCut {
        let mut cut = EyeCut {
            origin,
            nodes: [WideNode::EMPTY; CUT_NODES],
            len: 0,
            usable: false,
            stack: [Pending::ZERO; SMALL_STACK + CUT_CHILDREN],
        };
        if !origin.is_finite() || self.wide.stack_need() > SMALL_STACK {
            return cut;
        }
        let o = origin.to_array();
        let nodes = &self.wide.nodes;
        let mut items = [Item {
            node: 0,
            lane: 0,
            distance_squared: 0.0,
        }; CUT_CHILDREN];
        let mut n_items = 0usize;
        // Internal nodes whose boxes hold the eye, still to open; the root's lanes are tested by
        // every ray, as in the root traversal. Each opened node's children are at most
        // `CUT_CHILDREN` (or the cut is given up), so this never overflows.
        let mut walk = [0u32; CUT_CHILDREN];
        let mut sp = 1usize;
        while sp > 0 {
            sp -= 1;
            let index = walk[sp];
            let node = &nodes[index as usize];
            for lane in 0..WIDTH {
                let lo = [node.lo[0][lane], node.lo[1][lane], node.lo[2][lane]];
                let hi = [node.hi[0][lane], node.hi[1][lane], node.hi[2][lane]];
                if lo[0] > hi[0] {
                    continue; // an unused slot
                }
                if n_items + sp == CUT_CHILDREN {
                    return cut;
                }
                let holds_eye = (0..3).all(|a| lo[a] <= o[a] && o[a] <= hi[a]);
                if holds_eye && node.count[lane] == 0 {
                    walk[sp] = node.child[lane];
                    sp += 1;
                    continue;
                }
                let distance_squared = (0..3)
                    .map(|a| {
                        let d = (lo[a] - o[a]).max(o[a] - hi[a]).max(0.0);
                        d * d
                    })
                    .sum();
                items[n_items] = Item {
                    node: index,
                    lane: lane as u8,
                    distance_squared,
                };
                n_items += 1;
            }
        }
        // Nearest box first, so that a ray's first descent is likely the one that hits; the tree
        // order breaks ties, so the cut is deterministic.
        let items = &mut items[..n_items];
        items.sort_unstable_by(|a, b| {
            a.distance_squared
                .total_cmp(&b.distance_squared)
                .then(a.node.cmp(&b.node))
                .then(a.lane.cmp(&b.lane))
        });
        for (k, item) in items.iter().enumerate() {
            let from = &nodes[item.node as usize];
            let to = &mut cut.nodes[k / WIDTH];
            let (i, j) = (usize::from(item.lane), k % WIDTH);
            for a in 0..3 {
                to.lo[a][j] = from.lo[a][i];
                to.hi[a][j] = from.hi[a][i];
            }
            to.child[j] = from.child[i];
            to.count[j] = from.count[i];
        }
        cut.len = n_items.div_ceil(WIDTH);
        cut.usable = true;
        cut
    }

    /// [`Bvh::intersect_range`] for a ray from the cut's eye along `dir`: the same hit bit for
    /// bit, found from the cut instead of the root.
    pub fn intersect_from_eye(
        &self,
        cut: &mut EyeCut,
        dir: Vec3,
        t_min: f32,
        t_max: f32,
    ) -> Option<Hit> {
        let ray = PreparedRay::new(cut.origin, dir)?;
        if !cut.usable {
            return self.intersect_wide(&ray, t_min, t_max);
        }
        let EyeCut {
            nodes, len, stack, ..
        } = cut;
        self.intersect_wide_from(&nodes[..*len], &ray, t_min, t_max, stack)
    }
}
