//! A 4-wide BVH collapsed from the binary SAH tree, for CPU ray traversal.
//!
//! Primary rays start inside the boxes of the tube around them, so every ancestor of the hit
//! leaf is entered: the cost of a ray is the length of that path. Collapsing the binary tree into
//! 4-wide nodes halves the path, and storing the four child boxes as structure-of-arrays
//! (`[f32; 4]` per axis and side) lets one node test run as a few vector instructions (LLVM
//! autovectorises the fixed-size lane loops; no `std::simd`). The leaves are the binary tree's
//! leaves, so the triangles stay in [`super::Bvh::triangles`] order and no triangle is stored
//! twice. The binary tree stays the source of truth (and what the GPU uploads).

use glam::Vec3;
use wide::f32x4;

use super::block::{LANES, TriBlock, blocks_of, lane_mask, push_leaf};
use super::{BvhNode, BvhTriangle, GAMMA3, MAX_DEPTH};

/// Children per node.
pub(crate) const WIDTH: usize = 4;

/// Traversal stack size: each level pushes at most `WIDTH − 1` entries.
pub(crate) const WIDE_STACK: usize = (WIDTH - 1) * MAX_DEPTH as usize + 1;

/// One 4-wide node, 128 bytes (two cache lines), aligned so it never straddles a third.
///
/// Slot `i` is a child box `lo[axis][i] ..= hi[axis][i]` and either an internal node
/// (`count[i] == 0`, `child[i]` indexes [`WideBvh::nodes`]) or a leaf (`count[i] > 0`
/// triangles in the [`blocks_of`]`(count[i])` blocks of [`WideBvh::blocks`] from `child[i]`).
/// Unused slots have an inverted box (`lo = +∞`, `hi = −∞`), which [`entered`] masks out.
#[repr(C, align(64))]
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct WideNode {
    /// Lower corners per axis, lane per child.
    pub lo: [[f32; WIDTH]; 3],
    /// Upper corners per axis, lane per child.
    pub hi: [[f32; WIDTH]; 3],
    /// Child node index (internal) or first triangle (leaf).
    pub child: [u32; WIDTH],
    /// Triangle count of a leaf child; 0 for an internal child or an unused slot.
    pub count: [u32; WIDTH],
}

impl WideNode {
    pub(crate) const EMPTY: WideNode = WideNode {
        lo: [[f32::INFINITY; WIDTH]; 3],
        hi: [[f32::NEG_INFINITY; WIDTH]; 3],
        child: [0; WIDTH],
        count: [0; WIDTH],
    };
}

/// The collapsed hierarchy: nodes in depth-first order, root first.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct WideBvh {
    /// Nodes; node 0 is the root.
    pub nodes: Vec<WideNode>,
    /// The leaves' triangles, eight to a block, each leaf starting a block (in the order the
    /// depth-first collapse meets the leaves).
    pub blocks: Vec<TriBlock>,
    /// Wide nodes on the longest root-to-leaf path (1 for a lone root).
    pub levels: u32,
}

/// Lane-wise `a < b ? a : b`: one `minps` (a NaN in `a` yields `b`).
#[inline(always)]
fn min_lane(a: f32, b: f32) -> f32 {
    if a < b { a } else { b }
}

/// Lane-wise `a > b ? a : b`: one `maxps` (a NaN in `a` yields `b`).
#[inline(always)]
fn max_lane(a: f32, b: f32) -> f32 {
    if a > b { a } else { b }
}

/// Entry and exit parameters of a ray into the four child boxes of `node`, clipped to
/// `[t_min, t_max]`; lane `i` is entered when `near[i] <= far[i]`. The same arithmetic as the
/// binary tree's `PreparedRay::enter` (far end widened by `1 + 2γ₃`, so rounding never culls a
/// grazed box); `t_min` and `t_max` come last in the min/max chains so a NaN (zero direction
/// component on a slab plane) never survives into the comparison.
#[inline(always)]
pub(crate) fn slab4(
    node: &WideNode,
    origin: [f32; 3],
    inv_dir: [f32; 3],
    t_min: f32,
    t_max: f32,
) -> ([f32; WIDTH], [f32; WIDTH]) {
    let mut near = [0f32; WIDTH];
    let mut far = [0f32; WIDTH];
    let widen = 1.0 + 2.0 * GAMMA3;
    for i in 0..WIDTH {
        let lx = (node.lo[0][i] - origin[0]) * inv_dir[0];
        let hx = (node.hi[0][i] - origin[0]) * inv_dir[0];
        let ly = (node.lo[1][i] - origin[1]) * inv_dir[1];
        let hy = (node.hi[1][i] - origin[1]) * inv_dir[1];
        let lz = (node.lo[2][i] - origin[2]) * inv_dir[2];
        let hz = (node.hi[2][i] - origin[2]) * inv_dir[2];
        let n = max_lane(
            max_lane(
                max_lane(min_lane(lx, hx), min_lane(ly, hy)),
                min_lane(lz, hz),
            ),
            t_min,
        );
        let f = min_lane(
            min_lane(
                min_lane(max_lane(lx, hx), max_lane(ly, hy)),
                max_lane(lz, hz),
            ),
            t_max,
        );
        near[i] = n;
        far[i] = f * widen;
    }
    (near, far)
}

/// Bit `i` set when lane `i` of `node` holds a child and is entered.
#[inline(always)]
pub(crate) fn entered(node: &WideNode, near: &[f32; WIDTH], far: &[f32; WIDTH]) -> u32 {
    let mut mask = 0;
    for i in 0..WIDTH {
        // Real boxes have `lo <= hi`; unused slots are inverted.
        let hit = near[i] <= far[i] && node.lo[0][i] <= node.hi[0][i];
        mask |= u32::from(hit) << i;
    }
    mask
}

/// Squared distances from `p` to the four child boxes (0 inside, `+∞` for unused slots).
#[inline(always)]
pub(crate) fn box_distance_squared4(node: &WideNode, p: [f32; 3]) -> [f32; WIDTH] {
    std::array::from_fn(|i| {
        let mut acc = 0.0;
        for (a, &pa) in p.iter().enumerate() {
            let d = max_lane(max_lane(node.lo[a][i] - pa, pa - node.hi[a][i]), 0.0);
            acc += d * d;
        }
        acc
    })
}

/// A ray's origin and inverse direction splatted across the four lanes, for [`enter4`].
#[derive(Clone, Copy)]
pub(crate) struct RayLanes {
    origin: [f32x4; 3],
    inv_dir: [f32x4; 3],
}

impl RayLanes {
    #[inline(always)]
    pub fn new(origin: [f32; 3], inv_dir: [f32; 3]) -> RayLanes {
        RayLanes {
            origin: origin.map(f32x4::splat),
            inv_dir: inv_dir.map(f32x4::splat),
        }
    }
}

/// Lane-wise `a < b ? a : b`, SSE `minps` semantics (a NaN in either yields `b`) on every target.
#[inline(always)]
fn min4(a: f32x4, b: f32x4) -> f32x4 {
    #[cfg(target_feature = "sse")]
    {
        a.fast_min(b)
    }
    #[cfg(not(target_feature = "sse"))]
    {
        a.simd_lt(b).blend(a, b)
    }
}

/// Lane-wise `a > b ? a : b`, SSE `maxps` semantics (a NaN in either yields `b`) on every target.
#[inline(always)]
fn max4(a: f32x4, b: f32x4) -> f32x4 {
    #[cfg(target_feature = "sse")]
    {
        a.fast_max(b)
    }
    #[cfg(not(target_feature = "sse"))]
    {
        a.simd_gt(b).blend(a, b)
    }
}

/// [`slab4`] and [`entered`] in explicit vector form, the inner step of the single-ray
/// traversals: the entry parameters of the four child boxes and the mask of those entered
/// within `[t_min, t_max]`. Bit for bit the same arithmetic as [`slab4`] (the same products,
/// the same min/max chains with the clip values last), so the two agree on every lane; the mask
/// comes from one compare and `movmskps` rather than four scalar compares.
#[inline(always)]
pub(crate) fn enter4(node: &WideNode, ray: &RayLanes, t_min: f32x4, t_max: f32) -> (f32x4, u32) {
    BoxesFrom::new(node, &ray.origin).enter4(&ray.inv_dir, t_min, t_max)
}

/// A node's four child boxes relative to a ray origin, for the rays of one eye: what
/// [`enter4`] computes before it scales by the ray's inverse direction.
#[derive(Clone, Copy)]
pub(crate) struct BoxesFrom {
    lo: [f32x4; 3],
    hi: [f32x4; 3],
    /// The lanes that hold a child (`lo <= hi`; unused slots are inverted), as a bit mask.
    real: u32,
}

impl BoxesFrom {
    /// `node`'s boxes relative to `origin` (splatted per axis).
    #[inline(always)]
    pub fn new(node: &WideNode, origin: &[f32x4; 3]) -> BoxesFrom {
        let lo = node.lo.map(f32x4::from_array);
        let hi = node.hi.map(f32x4::from_array);
        let real = lo[0].simd_le(hi[0]).to_bitmask();
        BoxesFrom {
            lo: std::array::from_fn(|a| lo[a] - origin[a]),
            hi: std::array::from_fn(|a| hi[a] - origin[a]),
            real,
        }
    }

    /// [`enter4`] for the ray from the boxes' origin with inverse direction `inv_dir` (splatted
    /// per axis).
    #[inline(always)]
    pub fn enter4(&self, inv_dir: &[f32x4; 3], t_min: f32x4, t_max: f32) -> (f32x4, u32) {
        let widen = f32x4::splat(1.0 + 2.0 * GAMMA3);
        let lx = self.lo[0] * inv_dir[0];
        let hx = self.hi[0] * inv_dir[0];
        let ly = self.lo[1] * inv_dir[1];
        let hy = self.hi[1] * inv_dir[1];
        let lz = self.lo[2] * inv_dir[2];
        let hz = self.hi[2] * inv_dir[2];
        let near = max4(max4(max4(min4(lx, hx), min4(ly, hy)), min4(lz, hz)), t_min);
        let far = min4(
            min4(min4(max4(lx, hx), max4(ly, hy)), max4(lz, hz)),
            f32x4::splat(t_max),
        ) * widen;
        (near, near.simd_le(far).to_bitmask() & self.real)
    }
}

impl WideBvh {
    /// Entries a single-ray traversal stack can hold at most: each wide level pushes at most
    /// `WIDTH − 1` siblings.
    pub fn stack_need(&self) -> usize {
        (WIDTH - 1) * self.levels as usize + 1
    }

    /// Collapses a binary tree (root at `nodes[0]`, siblings adjacent) over `triangles`: each
    /// wide node takes its binary node's two children and repeatedly opens the internal child of
    /// largest surface area until it has four children or only leaves. Deterministic.
    pub fn collapse(binary: &[BvhNode], triangles: &[BvhTriangle]) -> WideBvh {
        let mut out = Collapse {
            binary,
            triangles,
            nodes: Vec::with_capacity(binary.len() / 2 + 1),
            blocks: Vec::with_capacity(triangles.len() / 2),
        };
        let root = &binary[0];
        let levels = if root.is_leaf() {
            let mut node = WideNode::EMPTY;
            let first = out.leaf(root);
            set_slot(&mut node, 0, root, first, root.count);
            out.nodes.push(node);
            1
        } else {
            out.collapse_into(0).1
        };
        WideBvh {
            nodes: out.nodes,
            blocks: out.blocks,
            levels,
        }
    }

    /// The triangles of the leaf whose first block is `first` and which holds `count`, in the
    /// binary leaf's order: source triangle and corners (world millimetres).
    #[inline(always)]
    pub fn leaf_triangles(
        &self,
        first: u32,
        count: u32,
    ) -> impl Iterator<Item = (u32, Vec3, Vec3, Vec3)> + '_ {
        let blocks = &self.blocks[first as usize..first as usize + blocks_of(count)];
        blocks.iter().enumerate().flat_map(move |(j, block)| {
            let valid = lane_mask(count, j);
            (0..LANES)
                .filter(move |&l| valid & (1 << l) != 0)
                .map(move |l| {
                    let (a, b, c) = block.corners(l);
                    (block.triangle[l], a, b, c)
                })
        })
    }
}

fn half_area(n: &BvhNode) -> f32 {
    let e = [
        n.max[0] - n.min[0],
        n.max[1] - n.min[1],
        n.max[2] - n.min[2],
    ];
    e[0] * e[1] + e[1] * e[2] + e[2] * e[0]
}

fn set_slot(node: &mut WideNode, i: usize, b: &BvhNode, child: u32, count: u32) {
    for a in 0..3 {
        node.lo[a][i] = b.min[a];
        node.hi[a][i] = b.max[a];
    }
    node.child[i] = child;
    node.count[i] = count;
}

/// A collapse in progress: the binary tree and what has been laid out so far.
struct Collapse<'a> {
    binary: &'a [BvhNode],
    triangles: &'a [BvhTriangle],
    nodes: Vec<WideNode>,
    blocks: Vec<TriBlock>,
}

impl Collapse<'_> {
    /// Lays out binary leaf `leaf`'s triangles as blocks; returns the first.
    fn leaf(&mut self, leaf: &BvhNode) -> u32 {
        let first = leaf.left_or_first as usize;
        push_leaf(
            &self.triangles[first..first + leaf.count as usize],
            &mut self.blocks,
        )
    }

    /// Appends the wide node for internal binary node `b` and (depth-first) its subtrees;
    /// returns its index and the wide levels of its subtree (itself included).
    fn collapse_into(&mut self, b: usize) -> (u32, u32) {
        let binary = self.binary;
        let index = self.nodes.len();
        self.nodes.push(WideNode::EMPTY);
        let first = binary[b].left_or_first as usize;
        let mut kids = [first, first + 1, 0, 0];
        let mut n = 2;
        while n < WIDTH {
            // The internal child with the largest area (first on ties) is opened in place, so the
            // children keep the binary tree's left-to-right order.
            let mut pick: Option<(usize, f32)> = None;
            for (j, &k) in kids[..n].iter().enumerate() {
                if !binary[k].is_leaf() {
                    let area = half_area(&binary[k]);
                    if pick.is_none_or(|(_, a)| area > a) {
                        pick = Some((j, area));
                    }
                }
            }
            let Some((j, _)) = pick else { break };
            let l = binary[kids[j]].left_or_first as usize;
            kids.copy_within(j + 1..n, j + 2);
            kids[j] = l;
            kids[j + 1] = l + 1;
            n += 1;
        }
        let mut levels = 1;
        for (i, &k) in kids[..n].iter().enumerate() {
            let node = &binary[k];
            if node.is_leaf() {
                let first = self.leaf(node);
                set_slot(&mut self.nodes[index], i, node, first, node.count);
            } else {
                let (child, below) = self.collapse_into(k);
                levels = levels.max(below + 1);
                set_slot(&mut self.nodes[index], i, node, child, 0);
            }
        }
        (index as u32, levels)
    }
}
