//! The bounding volume hierarchy: SAH-binned build and the flattened, GPU-uploadable layout.

use glam::Vec3;

use super::RaycastError;
use super::wide::WideBvh;
use crate::mesh::TriMesh;

/// One BVH node, 32 bytes, `#[repr(C)]` plain `f32`/`u32` so that the node array can be uploaded
/// to a GPU storage buffer as-is. In WGSL it is
/// `struct BvhNode { min: vec3<f32>, left_or_first: u32, max: vec3<f32>, count: u32 }`
/// (each `vec3<f32>` followed by a `u32` packs into 16 bytes, so the offsets agree).
///
/// - Internal node (`count == 0`): the children are nodes `left_or_first` and
///   `left_or_first + 1` (siblings are always adjacent).
/// - Leaf (`count > 0`): triangles `left_or_first .. left_or_first + count` of
///   [`Bvh::triangles`].
///
/// Node 0 is the root and bounds the whole mesh.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BvhNode {
    /// Lower corner of the node's box, world millimetres.
    pub min: [f32; 3],
    /// First child (internal) or first triangle (leaf).
    pub left_or_first: u32,
    /// Upper corner of the node's box, world millimetres.
    pub max: [f32; 3],
    /// Number of triangles for a leaf; 0 for an internal node.
    pub count: u32,
}

impl BvhNode {
    /// True for a leaf.
    pub fn is_leaf(&self) -> bool {
        self.count > 0
    }
}

/// One triangle in BVH leaf order, 48 bytes, `#[repr(C)]`: its three corners (in the mesh's
/// winding order, so the barycentrics of a hit refer to `mesh.triangles[triangle]`'s corners)
/// and its index in the source mesh. In WGSL: `struct BvhTriangle { v0: vec3<f32>, triangle: u32,
/// v1: vec3<f32>, pad1: u32, v2: vec3<f32>, pad2: u32 }`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BvhTriangle {
    /// First corner, world millimetres.
    pub v0: [f32; 3],
    /// Index of the triangle in the source [`TriMesh::triangles`].
    pub triangle: u32,
    /// Second corner.
    pub v1: [f32; 3],
    /// Padding to 16 bytes (always 0).
    pub pad1: u32,
    /// Third corner.
    pub v2: [f32; 3],
    /// Padding to 16 bytes (always 0).
    pub pad2: u32,
}

/// A bounding volume hierarchy over a triangle mesh, flattened into two arrays; see
/// [`BvhNode`] and [`BvhTriangle`] for the layout. The build is deterministic: the same mesh
/// gives the same arrays, bit for bit.
#[derive(Clone, Debug, PartialEq)]
pub struct Bvh {
    /// Nodes, root first; siblings adjacent.
    pub nodes: Vec<BvhNode>,
    /// Triangles in leaf order.
    pub triangles: Vec<BvhTriangle>,
    /// Longest root-to-leaf path, in edges (at most [`MAX_DEPTH`]).
    pub depth: u32,
    /// The same tree collapsed to 4-wide nodes, which the CPU ray queries traverse. Derived
    /// from `nodes` at build time: editing the public arrays afterwards does not update it.
    pub(super) wide: WideBvh,
}

/// The deepest tree the build makes, so that traversal stacks of `MAX_DEPTH + 1` entries never
/// overflow: below `MEDIAN_DEPTH` the build splits by SAH, deeper it halves the triangle range,
/// which reaches single triangles within 32 more levels for any `u32` count.
pub const MAX_DEPTH: u32 = 95;
const MEDIAN_DEPTH: u32 = 60;

/// SAH bins per axis.
const BINS: usize = 16;
/// Leaves never hold more triangles than this (the SAH decides below it).
const MAX_LEAF: u32 = 8;
/// SAH cost of one node traversal relative to one test of an eight-triangle block (the CPU
/// traversals test a leaf's triangles eight at a time, each leaf starting a block, so a leaf of
/// `n` triangles costs [`leaf_tests`]`(n)`). With every leaf of up to `MAX_LEAF` = 8 one block,
/// the tree hardly depends on it: session 23, the tracker's 32×32 fast path, ms a call
/// (`fast_path_32`, one thread; the knob read from a variable in a scratch build): 0.139–0.140
/// at 1.5, 2, 3, 4 and 6 (106,803 nodes at 3). Hits do not depend on the tree.
const TRAVERSAL_COST: f32 = 3.0;

/// The SAH's cost of testing `count` triangles: the blocks they fill.
fn leaf_tests(count: u32) -> f32 {
    (count as usize).div_ceil(super::block::LANES) as f32
}

#[derive(Clone, Copy)]
struct Aabb {
    min: Vec3,
    max: Vec3,
}

impl Aabb {
    const EMPTY: Aabb = Aabb {
        min: Vec3::splat(f32::INFINITY),
        max: Vec3::splat(f32::NEG_INFINITY),
    };

    fn grow(&mut self, other: &Aabb) {
        self.min = self.min.min(other.min);
        self.max = self.max.max(other.max);
    }

    fn grow_point(&mut self, p: Vec3) {
        self.min = self.min.min(p);
        self.max = self.max.max(p);
    }

    /// Half the surface area (the SAH only compares ratios); 0 for an empty box.
    fn half_area(&self) -> f32 {
        let e = self.max - self.min;
        if e.x < 0.0 || e.y < 0.0 || e.z < 0.0 {
            return 0.0;
        }
        e.x * e.y + e.y * e.z + e.z * e.x
    }
}

/// Per-triangle boxes and centroids, indexed by source triangle.
struct Items<'a> {
    boxes: &'a [Aabb],
    centroids: &'a [Vec3],
}

/// One subtree to build: where its triangles start in the final order, the bounds of their
/// boxes and of their centroids, and its depth.
#[derive(Clone, Copy)]
struct Task {
    first: usize,
    bounds: Aabb,
    cbounds: Aabb,
    depth: u32,
}

/// Subtrees over at least this many triangles build their two halves on two rayon tasks.
const PARALLEL_MIN: usize = 4096;

/// Builds the subtree over `order` (the triangles of `task`) and returns its root node and the
/// subtree's depth. Descendants are appended to `nodes` in depth-first order with each node's
/// two children adjacent and allocated when the node is visited, left subtree before right;
/// `offset` is the index in the final array of `nodes[0]`, so child indices come out final.
///
/// The layout, and so every index, is the same whether halves run in parallel or not: a
/// parallel right half is built into its own array and shifted into place afterwards. Box
/// bounds are min/max folds, which do not depend on the order of their terms, so the children's
/// bounds can be gathered by the partition pass itself instead of another pass per child.
fn build(
    order: &mut [u32],
    items: &Items<'_>,
    task: Task,
    nodes: &mut Vec<BvhNode>,
    offset: usize,
) -> (BvhNode, u32) {
    let count = order.len();
    let leaf = BvhNode {
        min: task.bounds.min.to_array(),
        left_or_first: task.first as u32,
        max: task.bounds.max.to_array(),
        count: count as u32,
    };
    let Some((left_count, sides)) = split(order, items, &task) else {
        return (leaf, task.depth);
    };
    let (left_order, right_order) = order.split_at_mut(left_count);
    let sides =
        sides.unwrap_or_else(|| [&*left_order, &*right_order].map(|part| bounds_of(part, items)));
    let [left_task, right_task] = [(sides[0], task.first), (sides[1], task.first + left_count)]
        .map(|((bounds, cbounds), first)| Task {
            first,
            bounds,
            cbounds,
            depth: task.depth + 1,
        });
    let pair = nodes.len();
    nodes.push(BvhNode::default());
    nodes.push(BvhNode::default());
    let (left, right, depth) = if count >= PARALLEL_MIN {
        let left_offset = offset + nodes.len();
        let ((left, left_depth, left_nodes), (right, right_depth, mut right_nodes)) = rayon::join(
            || {
                let mut out = Vec::new();
                let (node, depth) = build(left_order, items, left_task, &mut out, left_offset);
                (node, depth, out)
            },
            || {
                let mut out = Vec::new();
                let (node, depth) = build(right_order, items, right_task, &mut out, 0);
                (node, depth, out)
            },
        );
        let shift = (left_offset + left_nodes.len()) as u32;
        nodes.extend(left_nodes);
        let mut right = right;
        for node in std::iter::once(&mut right).chain(right_nodes.iter_mut()) {
            if !node.is_leaf() {
                node.left_or_first += shift;
            }
        }
        nodes.append(&mut right_nodes);
        (left, right, left_depth.max(right_depth))
    } else {
        let (left, left_depth) = build(left_order, items, left_task, nodes, offset);
        let (right, right_depth) = build(right_order, items, right_task, nodes, offset);
        (left, right, left_depth.max(right_depth))
    };
    nodes[pair] = left;
    nodes[pair + 1] = right;
    let internal = BvhNode {
        left_or_first: (offset + pair) as u32,
        count: 0,
        ..leaf
    };
    (internal, depth)
}

/// Box and centroid bounds of a child: `(bounds, cbounds)`.
type Sides = [(Aabb, Aabb); 2];

/// Box and centroid bounds of the triangles `part`.
fn bounds_of(part: &[u32], items: &Items<'_>) -> (Aabb, Aabb) {
    let (mut bounds, mut cbounds) = (Aabb::EMPTY, Aabb::EMPTY);
    for &i in part {
        bounds.grow(&items.boxes[i as usize]);
        cbounds.grow_point(items.centroids[i as usize]);
    }
    (bounds, cbounds)
}

/// How many of `order`'s triangles go to the left child, after reordering them, and the two
/// children's bounds when the partition pass gathered them; `None` for a leaf. Below
/// `MEDIAN_DEPTH` the binned SAH decides (a leaf when splitting costs no less and the range
/// fits `MAX_LEAF`); deeper, or when all centroids coincide, the range is halved as it is, and
/// a side the SAH plane leaves empty also falls back to halving.
fn split(order: &mut [u32], items: &Items<'_>, task: &Task) -> Option<(usize, Option<Sides>)> {
    let count = order.len();
    if count == 1 {
        return None;
    }
    let sah = if task.depth < MEDIAN_DEPTH {
        sah_split(
            order,
            items.boxes,
            items.centroids,
            &task.cbounds,
            &task.bounds,
        )
    } else {
        None
    };
    let Some((axis, bin, cost)) = sah else {
        return if count as u32 <= MAX_LEAF && task.depth < MEDIAN_DEPTH {
            None
        } else {
            Some((count / 2, None))
        };
    };
    let leaf_cost = leaf_tests(count as u32) * task.bounds.half_area();
    if cost >= leaf_cost && count as u32 <= MAX_LEAF {
        return None;
    }
    let (k, sides) = partition(order, items, &task.cbounds, axis, bin);
    Some(if k == 0 || k == count {
        (count / 2, None)
    } else {
        (k, Some(sides))
    })
}

/// Moves the triangles whose centroid bins below `bin` on `axis` to the front (a fixed
/// sequence of swaps, so deterministic) and returns how many there are, with the bounds of
/// both sides gathered on the way.
fn partition(
    order: &mut [u32],
    items: &Items<'_>,
    cbounds: &Aabb,
    axis: usize,
    bin: usize,
) -> (usize, Sides) {
    let mut sides = [(Aabb::EMPTY, Aabb::EMPTY); 2];
    let mut k = 0;
    for j in 0..order.len() {
        let i = order[j] as usize;
        let c = items.centroids[i];
        let left = bin_of(c, cbounds, axis) < bin;
        let side = &mut sides[usize::from(!left)];
        side.0.grow(&items.boxes[i]);
        side.1.grow_point(c);
        if left {
            order.swap(k, j);
            k += 1;
        }
    }
    (k, sides)
}

impl Bvh {
    /// Builds the hierarchy with a binned surface-area heuristic (16 bins on each axis).
    ///
    /// Rejects an empty mesh, indices past the vertex array and non-finite positions.
    pub fn new(mesh: &TriMesh) -> Result<Bvh, RaycastError> {
        if mesh.triangles.is_empty() {
            return Err(RaycastError::EmptyMesh);
        }
        if mesh.triangles.len() > (u32::MAX / 2) as usize {
            return Err(RaycastError::TooManyTriangles {
                count: mesh.triangles.len(),
            });
        }
        if let Some((vertex, p)) = mesh
            .positions_mm
            .iter()
            .enumerate()
            .find(|(_, p)| !p.is_finite())
        {
            return Err(RaycastError::NonFiniteVertex {
                vertex,
                value: format!("{p}"),
            });
        }
        let vertex_count = mesh.positions_mm.len();
        let mut corners = Vec::with_capacity(mesh.triangles.len());
        for (triangle, tri) in mesh.triangles.iter().enumerate() {
            if let Some(&index) = tri.iter().find(|&&i| i as usize >= vertex_count) {
                return Err(RaycastError::IndexOutOfRange {
                    triangle,
                    index,
                    vertex_count,
                });
            }
            corners.push(tri.map(|i| mesh.positions_mm[i as usize]));
        }
        Ok(Self::from_corners(&corners))
    }

    fn from_corners(corners: &[[Vec3; 3]]) -> Bvh {
        let n = corners.len();
        let boxes: Vec<Aabb> = corners
            .iter()
            .map(|c| Aabb {
                min: c[0].min(c[1]).min(c[2]),
                max: c[0].max(c[1]).max(c[2]),
            })
            .collect();
        let centroids: Vec<Vec3> = boxes.iter().map(|b| (b.min + b.max) * 0.5).collect();
        let mut order: Vec<u32> = (0..n as u32).collect();
        let (mut bounds, mut cbounds) = (Aabb::EMPTY, Aabb::EMPTY);
        for (b, &c) in boxes.iter().zip(&centroids) {
            bounds.grow(b);
            cbounds.grow_point(c);
        }
        let items = Items {
            boxes: &boxes,
            centroids: &centroids,
        };
        // Node 0 is the root; `build` lays out everything below it.
        let mut nodes = Vec::with_capacity(2 * n);
        nodes.push(BvhNode::default());
        let task = Task {
            first: 0,
            bounds,
            cbounds,
            depth: 0,
        };
        let (root, depth_max) = build(&mut order, &items, task, &mut nodes, 0);
        nodes[0] = root;
        let triangles: Vec<BvhTriangle> = order
            .iter()
            .map(|&i| {
                let [a, b, c] = corners[i as usize];
                BvhTriangle {
                    v0: a.to_array(),
                    triangle: i,
                    v1: b.to_array(),
                    pad1: 0,
                    v2: c.to_array(),
                    pad2: 0,
                }
            })
            .collect();
        let wide = WideBvh::collapse(&nodes, &triangles);
        Bvh {
            nodes,
            triangles,
            depth: depth_max,
            wide,
        }
    }

    /// Lower and upper corners of the whole mesh, world millimetres.
    pub fn bounds_mm(&self) -> (Vec3, Vec3) {
        let root = self.nodes[0];
        (Vec3::from_array(root.min), Vec3::from_array(root.max))
    }
}

/// The bin of a centroid along `axis`; the same function sorts and partitions, so both agree.
#[inline]
fn bin_of(c: Vec3, cbounds: &Aabb, axis: usize) -> usize {
    let lo = cbounds.min[axis];
    let extent = cbounds.max[axis] - lo;
    let b = ((c[axis] - lo) * (BINS as f32 / extent)) as usize;
    b.min(BINS - 1)
}

/// Best `(axis, first right bin, SAH cost)` over all axes, or `None` when every centroid
/// coincides. Cost = traversal·A(parent) + Σ N_side·A(side), in half-areas. One pass over the
/// items bins all three axes (box growth is a min/max fold, so the bins are those of three
/// passes); axes whose centroid extent is zero are not binned.
fn sah_split(
    items: &[u32],
    boxes: &[Aabb],
    centroids: &[Vec3],
    cbounds: &Aabb,
    bounds: &Aabb,
) -> Option<(usize, usize, f32)> {
    let extent = cbounds.max - cbounds.min;
    let usable = [0, 1, 2].map(|axis| !(extent[axis].is_nan() || extent[axis] <= 0.0));
    if !usable.contains(&true) {
        return None;
    }
    let mut bin_boxes = [[Aabb::EMPTY; BINS]; 3];
    let mut bin_counts = [[0u32; BINS]; 3];
    for &i in items {
        let (c, bx) = (centroids[i as usize], &boxes[i as usize]);
        for axis in 0..3 {
            if usable[axis] {
                let b = bin_of(c, cbounds, axis);
                bin_boxes[axis][b].grow(bx);
                bin_counts[axis][b] += 1;
            }
        }
    }
    let mut best: Option<(usize, usize, f32)> = None;
    for axis in (0..3).filter(|&axis| usable[axis]) {
        sweep(axis, &bin_boxes[axis], &bin_counts[axis], bounds, &mut best);
    }
    best
}

/// The SAH sweep over one axis's bins: keeps in `best` the cheapest plane so far (a strictly
/// lower cost replaces it, so earlier axes and planes win ties).
fn sweep(
    axis: usize,
    bin_boxes: &[Aabb; BINS],
    bin_counts: &[u32; BINS],
    bounds: &Aabb,
    best: &mut Option<(usize, usize, f32)>,
) {
    // Sweep from the right: right_cost[k] for the planes between bins k-1 and k.
    let mut right_cost = [0f32; BINS];
    let mut acc = Aabb::EMPTY;
    let mut count = 0u32;
    for k in (1..BINS).rev() {
        acc.grow(&bin_boxes[k]);
        count += bin_counts[k];
        right_cost[k] = if count > 0 {
            leaf_tests(count) * acc.half_area()
        } else {
            f32::INFINITY
        };
    }
    let mut acc = Aabb::EMPTY;
    let mut count = 0u32;
    for k in 1..BINS {
        acc.grow(&bin_boxes[k - 1]);
        count += bin_counts[k - 1];
        if count == 0 {
            continue;
        }
        let cost = TRAVERSAL_COST * bounds.half_area()
            + leaf_tests(count) * acc.half_area()
            + right_cost[k];
        if cost.is_finite() && best.is_none_or(|(_, _, c)| cost < c) {
            *best = Some((axis, k, cost));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::raycast::shapes::tube_network;
    use crate::seed::stream;
    use rand::Rng;

    struct Task0 {
        node: usize,
        start: usize,
        count: usize,
        depth: u32,
    }

    /// The serial stack build the recursive, parallel one replaced: the same tree must come out.
    fn reference(corners: &[[Vec3; 3]]) -> (Vec<BvhNode>, Vec<u32>, u32) {
        let n = corners.len();
        let boxes: Vec<Aabb> = corners
            .iter()
            .map(|c| Aabb {
                min: c[0].min(c[1]).min(c[2]),
                max: c[0].max(c[1]).max(c[2]),
            })
            .collect();
        let centroids: Vec<Vec3> = boxes.iter().map(|b| (b.min + b.max) * 0.5).collect();
        let mut order: Vec<u32> = (0..n as u32).collect();
        let mut nodes = Vec::with_capacity(2 * n);
        nodes.push(BvhNode::default());
        let mut depth_max = 0;
        let mut stack = vec![Task0 {
            node: 0,
            start: 0,
            count: n,
            depth: 0,
        }];
        while let Some(task) = stack.pop() {
            depth_max = depth_max.max(task.depth);
            let range = task.start..task.start + task.count;
            let mut bounds = Aabb::EMPTY;
            let mut cbounds = Aabb::EMPTY;
            for &i in &order[range.clone()] {
                bounds.grow(&boxes[i as usize]);
                cbounds.grow_point(centroids[i as usize]);
            }
            let node = &mut nodes[task.node];
            node.min = bounds.min.to_array();
            node.max = bounds.max.to_array();
            node.left_or_first = task.start as u32;
            node.count = task.count as u32;
            if task.count == 1 {
                continue;
            }

            let split = if task.depth < MEDIAN_DEPTH {
                sah_split_reference(&order[range.clone()], &boxes, &centroids, &cbounds, &bounds)
            } else {
                None
            };
            let left_count = match split {
                Some((axis, bin, cost)) => {
                    let leaf_cost = leaf_tests(task.count as u32) * bounds.half_area();
                    if cost >= leaf_cost && task.count as u32 <= MAX_LEAF {
                        continue;
                    }
                    let slice = &mut order[range.clone()];
                    let k = partition_reference(slice, |i| {
                        bin_of(centroids[i as usize], &cbounds, axis) < bin
                    });
                    if k == 0 || k == task.count {
                        task.count / 2
                    } else {
                        k
                    }
                }
                None => {
                    // All centroids coincide (or the tree is deep): halve the range as it is.
                    if task.count as u32 <= MAX_LEAF && task.depth < MEDIAN_DEPTH {
                        continue;
                    }
                    task.count / 2
                }
            };
            let left = nodes.len();
            nodes[task.node].left_or_first = left as u32;
            nodes[task.node].count = 0;
            nodes.push(BvhNode::default());
            nodes.push(BvhNode::default());
            // Right pushed first so the left subtree is built (and laid out) first.
            stack.push(Task0 {
                node: left + 1,
                start: task.start + left_count,
                count: task.count - left_count,
                depth: task.depth + 1,
            });
            stack.push(Task0 {
                node: left,
                start: task.start,
                count: left_count,
                depth: task.depth + 1,
            });
        }
        (nodes, order, depth_max)
    }

    /// The per-axis SAH binning the one-pass binning replaced (the sweep over the bins is shared).
    fn sah_split_reference(
        items: &[u32],
        boxes: &[Aabb],
        centroids: &[Vec3],
        cbounds: &Aabb,
        bounds: &Aabb,
    ) -> Option<(usize, usize, f32)> {
        let mut best: Option<(usize, usize, f32)> = None;
        for axis in 0..3 {
            let extent = cbounds.max[axis] - cbounds.min[axis];
            if extent.is_nan() || extent <= 0.0 {
                continue;
            }
            let mut bin_boxes = [Aabb::EMPTY; BINS];
            let mut bin_counts = [0u32; BINS];
            for &i in items {
                let b = bin_of(centroids[i as usize], cbounds, axis);
                bin_boxes[b].grow(&boxes[i as usize]);
                bin_counts[b] += 1;
            }
            sweep(axis, &bin_boxes, &bin_counts, bounds, &mut best);
        }
        best
    }

    /// Stable-order-independent in-place partition: moves the items for which `left` holds to the
    /// front and returns how many there are. Deterministic (a fixed sequence of swaps).
    fn partition_reference(items: &mut [u32], left: impl Fn(u32) -> bool) -> usize {
        let mut k = 0;
        for j in 0..items.len() {
            if left(items[j]) {
                items.swap(k, j);
                k += 1;
            }
        }
        k
    }

    fn corners_of(mesh: &TriMesh) -> Vec<[Vec3; 3]> {
        mesh.triangles
            .iter()
            .map(|t| t.map(|i| mesh.positions_mm[i as usize]))
            .collect()
    }

    #[test]
    fn parallel_build_equals_the_serial_reference() {
        // A tube network large enough for several parallel levels, and random triangle soups
        // (duplicates and coincident centroids included) small and large.
        let mut cases = vec![corners_of(&tube_network(9.0, 60.0, 6, 96, 0.25))];
        assert!(
            cases[0].len() >= 8 * PARALLEL_MIN,
            "{} triangles",
            cases[0].len()
        );
        let mut rng = stream(11, "bvh.test.soup", 0);
        for n in [1usize, 2, 9, 300, 20_000] {
            let mut soup: Vec<[Vec3; 3]> = (0..n)
                .map(|_| {
                    let c = Vec3::new(rng.random(), rng.random(), rng.random()) * 50.0;
                    [0, 1, 2].map(|_| c + Vec3::new(rng.random(), rng.random(), rng.random()))
                })
                .collect();
            if n > 2 {
                let copy = soup[0];
                soup[n / 2] = copy;
                soup[n - 1] = copy;
            }
            cases.push(soup);
        }
        cases.push(vec![[Vec3::ZERO, Vec3::X, Vec3::Y]; 5000]);
        for corners in &cases {
            let (nodes, order, depth) = reference(corners);
            let bvh = Bvh::from_corners(corners);
            assert_eq!(bvh.nodes, nodes, "{} triangles", corners.len());
            let built: Vec<u32> = bvh.triangles.iter().map(|t| t.triangle).collect();
            assert_eq!(built, order);
            assert_eq!(bvh.depth, depth);
        }
    }
}
