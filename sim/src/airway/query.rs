//! Exact nearest-point queries over every centerline segment, through a bounding-volume
//! hierarchy built once per airway.
//!
//! The hierarchy is 4-wide: each node stores the boxes of its (up to) four children side by
//! side, one coordinate per SIMD lane, so one node visit tests four boxes at once and touches
//! one small block of memory. Children are split at the median segment along the widest axis,
//! twice. A query visits children nearest first and skips every box farther than the best
//! segment so far, with a fixed-size stack: no allocation per call. A grown adult tree has
//! tens of thousands of segments, so a query visits about five to ten nodes.
//!
//! Exactness: a segment's distance is computed by one function ([`closest_on_segment`]) whether
//! it is reached through the hierarchy or by a brute-force scan, boxes are inflated by a margin
//! far above f32 rounding so no box is skipped wrongly, and ties go to the lowest canonical
//! segment index. So the answer equals a brute-force scan's bit for bit.

use glam::{Vec3, Vec4};

use crate::anatomy::{AirwayTree, BranchId};

/// Most segments in a leaf: a leaf's segments fill two or three cache lines, about what one
/// node visit costs.
const LEAF_SIZE: usize = 6;

/// Traversal stack depth. Each level of median splits quarters the segment count, so depth
/// stays below 17 for any `u32` number of segments; each visit pushes at most three entries
/// beyond the one it pops.
const STACK_DEPTH: usize = 64;

/// The nearest centerline point to a query point and what the tracker and flights need about it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CenterlineHit {
    /// The branch whose centerline it is on.
    pub branch: BranchId,
    /// The segment within that branch: it runs from `points_mm[segment]` to
    /// `points_mm[segment + 1]`.
    pub segment: u32,
    /// Position along the segment, 0 at its start and 1 at its end.
    pub t: f32,
    /// The nearest centerline point, LPS millimetres.
    pub point_mm: Vec3,
    /// Distance from the query point to `point_mm`, millimetres.
    pub distance_mm: f32,
    /// Lumen radius at `point_mm`, interpolated linearly between the segment's end radii, mm.
    pub radius_mm: f32,
    /// Arc length from the branch's first centerline point to `point_mm`, millimetres (the same
    /// measure as the mesh's `along_mm` surface coordinate).
    pub along_mm: f32,
    /// Unit direction of the segment, proximal to distal. A zero-length segment takes its
    /// branch's overall direction.
    pub tangent: Vec3,
}

/// The data a query touches for every candidate segment, in hierarchy order.
#[derive(Clone, Copy, Debug)]
struct Segment {
    start_mm: Vec3,
    /// `end - start`.
    delta_mm: Vec3,
    /// `1 / |delta|²`, or 0 for a zero-length segment (whose nearest point is then its start).
    inv_length_sq: f32,
    /// Index in canonical order (branch id, then point index): breaks ties and finds the
    /// segment's [`SegmentInfo`].
    canonical: u32,
}

/// What a hit reports about a segment, in canonical order; read once per query.
#[derive(Clone, Copy, Debug)]
struct SegmentInfo {
    branch: BranchId,
    index: u32,
    along_start_mm: f32,
    length_mm: f32,
    radius_start_mm: f32,
    radius_end_mm: f32,
    tangent: Vec3,
}

/// A hierarchy node: the boxes of up to four children, lane `k` for child `k`. Unused lanes
/// have empty boxes (min +∞, max −∞), whose distance is +∞, so they are never visited.
#[derive(Clone, Copy, Debug)]
struct Node {
    min_x: Vec4,
    min_y: Vec4,
    min_z: Vec4,
    max_x: Vec4,
    max_y: Vec4,
    max_z: Vec4,
    /// The largest end radius of any segment below each child, for the lumen-gated search.
    max_radius_mm: Vec4,
    /// Inner child: its node index. Leaf child: its first segment (hierarchy order).
    child: [u32; 4],
    /// Leaf child: its number of segments (≥ 1). Inner child or unused lane: 0.
    count: [u32; 4],
}

impl Node {
    const EMPTY: Node = Node {
        min_x: Vec4::INFINITY,
        min_y: Vec4::INFINITY,
        min_z: Vec4::INFINITY,
        max_x: Vec4::NEG_INFINITY,
        max_y: Vec4::NEG_INFINITY,
        max_z: Vec4::NEG_INFINITY,
        max_radius_mm: Vec4::ZERO,
        child: [0; 4],
        count: [0; 4],
    };

    /// Squared distances from `p` to the four child boxes (0 inside, +∞ for unused lanes).
    #[inline(always)]
    fn distances_sq(&self, p: Vec3) -> Vec4 {
        let (px, py, pz) = (Vec4::splat(p.x), Vec4::splat(p.y), Vec4::splat(p.z));
        let dx = (self.min_x - px).max(px - self.max_x).max(Vec4::ZERO);
        let dy = (self.min_y - py).max(py - self.max_y).max(Vec4::ZERO);
        let dz = (self.min_z - pz).max(pz - self.max_z).max(Vec4::ZERO);
        dx * dx + dy * dy + dz * dz
    }
}

/// The centerline search structure of an airway.
#[derive(Clone, Debug)]
pub(crate) struct CenterlineIndex {
    /// Root first; empty only for a tree without segments.
    nodes: Vec<Node>,
    segments: Vec<Segment>,
    infos: Vec<SegmentInfo>,
}

/// A child box under construction.
struct ChildBox {
    lo: Vec3,
    hi: Vec3,
    max_radius_mm: f32,
}

/// The best candidate so far.
#[derive(Clone, Copy)]
struct Best {
    distance_sq: f32,
    canonical: u32,
    t: f32,
    point_mm: Vec3,
}

/// Nearest point on a segment to `p`: its parameter `t` in [0, 1], the point, and the squared
/// distance. Written once and used by both the hierarchy and the brute-force oracle, so both
/// agree bit for bit; no `mul_add`, so results are the same on every platform.
#[inline]
fn closest_on_segment(s: &Segment, p: Vec3) -> (f32, Vec3, f32) {
    let t = ((p - s.start_mm).dot(s.delta_mm) * s.inv_length_sq).clamp(0.0, 1.0);
    let q = s.start_mm + s.delta_mm * t;
    (t, q, (p - q).length_squared())
}

/// Inflation of leaf boxes: the computed nearest point `start + delta * t` can fall a few ulps
/// outside the exact box of the endpoints, and a box must never be farther than its segments.
fn box_margin_mm(lo: Vec3, hi: Vec3) -> f32 {
    let magnitude = lo.abs().max(hi.abs()).max_element();
    1e-3_f32.max(magnitude * 1e-5)
}

impl CenterlineIndex {
    /// Builds the hierarchy over every segment of a validated tree (every branch has at least
    /// two points and one radius per point).
    pub(crate) fn build(tree: &AirwayTree) -> Self {
        let mut raw = Vec::new();
        let mut infos = Vec::new();
        for b in &tree.branches {
            let mut along_mm = 0.0_f32;
            for (k, (w, r)) in b
                .points_mm
                .windows(2)
                .zip(b.radii_mm.windows(2))
                .enumerate()
            {
                let delta = w[1] - w[0];
                let length_sq = delta.length_squared();
                let length_mm = w[0].distance(w[1]);
                let tangent = delta.try_normalize().unwrap_or_else(|| b.direction());
                raw.push(Segment {
                    start_mm: w[0],
                    delta_mm: delta,
                    inv_length_sq: if length_sq > 0.0 {
                        1.0 / length_sq
                    } else {
                        0.0
                    },
                    canonical: infos.len() as u32,
                });
                infos.push(SegmentInfo {
                    branch: b.id,
                    index: k as u32,
                    along_start_mm: along_mm,
                    length_mm,
                    radius_start_mm: r[0],
                    radius_end_mm: r[1],
                    tangent,
                });
                // Summed the same way as `Branch::length_mm`, so the last point's along equals it.
                along_mm += length_mm;
            }
        }
        let mut index = Self {
            nodes: Vec::with_capacity(raw.len() / LEAF_SIZE + 1),
            segments: Vec::with_capacity(raw.len()),
            infos,
        };
        if !raw.is_empty() {
            let centroids: Vec<Vec3> = raw.iter().map(|s| s.start_mm + s.delta_mm * 0.5).collect();
            let mut order: Vec<u32> = (0..raw.len() as u32).collect();
            index.build_node(&raw, &centroids, &mut order);
        }
        index
    }

    /// The inflated box and largest radius of the segments `items` (canonical indices).
    fn child_box(&self, raw: &[Segment], items: &[u32]) -> ChildBox {
        let (mut lo, mut hi) = (Vec3::INFINITY, Vec3::NEG_INFINITY);
        let mut max_radius_mm = 0.0_f32;
        for &i in items {
            let s = &raw[i as usize];
            let info = &self.infos[i as usize];
            let end = s.start_mm + s.delta_mm;
            lo = lo.min(s.start_mm).min(end);
            hi = hi.max(s.start_mm).max(end);
            max_radius_mm = max_radius_mm
                .max(info.radius_start_mm)
                .max(info.radius_end_mm);
        }
        let margin = Vec3::splat(box_margin_mm(lo, hi));
        ChildBox {
            lo: lo - margin,
            hi: hi + margin,
            max_radius_mm,
        }
    }

    /// Sorts `items` along the widest centroid axis and returns the median split point; `None`
    /// when all centroids coincide (nothing to split on).
    fn split(centroids: &[Vec3], items: &mut [u32]) -> Option<usize> {
        let (mut lo, mut hi) = (Vec3::INFINITY, Vec3::NEG_INFINITY);
        for &i in items.iter() {
            lo = lo.min(centroids[i as usize]);
            hi = hi.max(centroids[i as usize]);
        }
        let extent = hi - lo;
        if items.len() < 2 || extent.max_element() <= 0.0 {
            return None;
        }
        let axis = if extent.x >= extent.y && extent.x >= extent.z {
            0
        } else if extent.y >= extent.z {
            1
        } else {
            2
        };
        // Sorting on (centroid, canonical index) makes the split independent of input order.
        items.sort_unstable_by(|&a, &b| {
            centroids[a as usize][axis]
                .total_cmp(&centroids[b as usize][axis])
                .then(a.cmp(&b))
        });
        Some(items.len() / 2)
    }

    /// Appends the node over `items` (canonical indices) and its subtree; returns its index.
    fn build_node(&mut self, raw: &[Segment], centroids: &[Vec3], items: &mut [u32]) -> u32 {
        let node_index = self.nodes.len();
        self.nodes.push(Node::EMPTY);
        // Up to four groups: halves, then halves of halves (a group that cannot be split, or is
        // already small, stays whole).
        let mut groups: Vec<&mut [u32]> = Vec::with_capacity(4);
        match Self::split(centroids, items) {
            None => groups.push(items),
            Some(mid) => {
                let (a, b) = items.split_at_mut(mid);
                for half in [a, b] {
                    let mid = if half.len() <= LEAF_SIZE {
                        None
                    } else {
                        Self::split(centroids, half)
                    };
                    match mid {
                        None => groups.push(half),
                        Some(mid) => {
                            let (c, d) = half.split_at_mut(mid);
                            groups.push(c);
                            groups.push(d);
                        }
                    }
                }
            }
        }
        let mut node = Node::EMPTY;
        for (lane, group) in groups.into_iter().enumerate() {
            let b = self.child_box(raw, group);
            node.min_x[lane] = b.lo.x;
            node.min_y[lane] = b.lo.y;
            node.min_z[lane] = b.lo.z;
            node.max_x[lane] = b.hi.x;
            node.max_y[lane] = b.hi.y;
            node.max_z[lane] = b.hi.z;
            node.max_radius_mm[lane] = b.max_radius_mm;
            // A group too small to split further, or whose centroids all coincide, is a leaf.
            let first = centroids[group[0] as usize];
            let coincide = group.iter().all(|&i| centroids[i as usize] == first);
            if group.len() <= LEAF_SIZE || coincide {
                node.child[lane] = self.segments.len() as u32;
                node.count[lane] = group.len() as u32;
                self.segments.extend(group.iter().map(|&i| raw[i as usize]));
            } else {
                node.child[lane] = self.build_node(raw, centroids, group);
            }
        }
        self.nodes[node_index] = node;
        node_index as u32
    }

    /// The best segment for `p` among those `accept`ed. Children whose box is farther than the
    /// best so far are skipped, and so are those whose distance exceeds `limit_sq` (per lane).
    #[inline]
    fn search(
        &self,
        p: Vec3,
        limit_sq: impl Fn(&Node) -> Vec4,
        accept: impl Fn(&Segment, f32, f32) -> bool,
    ) -> Option<Best> {
        if !p.is_finite() || self.nodes.is_empty() {
            return None;
        }
        let mut best = Best {
            distance_sq: f32::INFINITY,
            canonical: u32::MAX,
            t: 0.0,
            point_mm: Vec3::ZERO,
        };
        let mut stack = [(0_u32, 0.0_f32); STACK_DEPTH];
        let mut depth = 1;
        while depth > 0 {
            depth -= 1;
            let (node_index, node_distance_sq) = stack[depth];
            if node_distance_sq > best.distance_sq {
                continue;
            }
            let node = &self.nodes[node_index as usize];
            let d4 = node.distances_sq(p);
            let limit = limit_sq(node);
            // Order the live lanes nearest first (insertion sort of at most four).
            let mut lanes = [(0.0_f32, 0_usize); 4];
            let mut live = 0;
            for lane in 0..4 {
                let d = d4[lane];
                if d <= best.distance_sq && d <= limit[lane] {
                    let mut k = live;
                    while k > 0 && lanes[k - 1].0 > d {
                        lanes[k] = lanes[k - 1];
                        k -= 1;
                    }
                    lanes[k] = (d, lane);
                    live += 1;
                }
            }
            // Leaves now, nearest first, to tighten `best`; inner children go on the stack
            // farthest first, so the nearest is popped next.
            let mut inner = [(0_u32, 0.0_f32); 4];
            let mut inner_count = 0;
            for &(d, lane) in &lanes[..live] {
                if d > best.distance_sq {
                    break;
                }
                let count = node.count[lane] as usize;
                if count == 0 {
                    inner[inner_count] = (node.child[lane], d);
                    inner_count += 1;
                    continue;
                }
                let first = node.child[lane] as usize;
                for s in &self.segments[first..first + count] {
                    let (t, q, d2) = closest_on_segment(s, p);
                    let better = d2 < best.distance_sq
                        || (d2 == best.distance_sq && s.canonical < best.canonical);
                    if better && accept(s, t, d2) {
                        best = Best {
                            distance_sq: d2,
                            canonical: s.canonical,
                            t,
                            point_mm: q,
                        };
                    }
                }
            }
            for &entry in inner[..inner_count].iter().rev() {
                stack[depth] = entry;
                depth += 1;
            }
        }
        (best.canonical != u32::MAX).then_some(best)
    }

    /// The hit for a chosen segment: one look-up of its [`SegmentInfo`], nothing from the tree
    /// (which would be several dependent memory reads).
    fn hit(&self, best: Best) -> CenterlineHit {
        let info = &self.infos[best.canonical as usize];
        let t = best.t;
        CenterlineHit {
            branch: info.branch,
            segment: info.index,
            t,
            point_mm: best.point_mm,
            distance_mm: best.distance_sq.sqrt(),
            radius_mm: info.radius_start_mm + (info.radius_end_mm - info.radius_start_mm) * t,
            along_mm: info.along_start_mm + info.length_mm * t,
            tangent: info.tangent,
        }
    }

    /// The exact nearest centerline point to `p`; `None` when `p` is not finite.
    pub(crate) fn nearest(&self, p: Vec3) -> Option<CenterlineHit> {
        self.search(p, |_| Vec4::INFINITY, |_, _, _| true)
            .map(|best| self.hit(best))
    }

    /// The nearest centerline point whose distance is at most its interpolated radius ×
    /// `radius_factor`.
    pub(crate) fn nearest_within_lumen(
        &self,
        p: Vec3,
        radius_factor: f32,
    ) -> Option<CenterlineHit> {
        // The limit is loosened by a relative 1e-5 so that interpolation rounding (a radius a few
        // ulps above the larger end radius) can never prune a segment that would be accepted.
        let scale = radius_factor * (1.0 + 1e-5);
        let limit_sq = |node: &Node| {
            let r = node.max_radius_mm * scale;
            r * r
        };
        let accept = |s: &Segment, t: f32, d2: f32| {
            let info = &self.infos[s.canonical as usize];
            let r = (info.radius_start_mm + (info.radius_end_mm - info.radius_start_mm) * t)
                * radius_factor;
            d2 <= r * r
        };
        self.search(p, limit_sq, accept).map(|best| self.hit(best))
    }

    /// Number of centerline segments indexed.
    #[cfg(test)]
    pub(crate) fn segment_count(&self) -> usize {
        self.infos.len()
    }

    /// The brute-force answer the hierarchy must reproduce exactly: every segment in canonical
    /// order, keeping the first strictly better one.
    #[cfg(test)]
    pub(crate) fn brute_force(&self, p: Vec3, radius_factor: Option<f32>) -> Option<CenterlineHit> {
        let mut by_canonical = self.segments.clone();
        by_canonical.sort_by_key(|s| s.canonical);
        let mut best: Option<Best> = None;
        for s in &by_canonical {
            let (t, q, d2) = closest_on_segment(s, p);
            if let Some(factor) = radius_factor {
                let info = &self.infos[s.canonical as usize];
                let r = (info.radius_start_mm + (info.radius_end_mm - info.radius_start_mm) * t)
                    * factor;
                if d2 > r * r {
                    continue;
                }
            }
            if best.is_none_or(|b| d2 < b.distance_sq) {
                best = Some(Best {
                    distance_sq: d2,
                    canonical: s.canonical,
                    t,
                    point_mm: q,
                });
            }
        }
        best.map(|b| self.hit(b))
    }
}

#[cfg(test)]
mod tests {
    use glam::Vec3;
    use rand::Rng;

    use super::*;
    use crate::airway::fixtures::{branch, random_tree, small_tree};
    use crate::anatomy::TreeParams;
    use crate::seed::stream;

    fn random_point(rng: &mut crate::seed::Stream, spread_mm: f32) -> Vec3 {
        Vec3::new(
            rng.random_range(-spread_mm..spread_mm),
            rng.random_range(-spread_mm..spread_mm),
            rng.random_range(-2.0 * spread_mm..spread_mm),
        )
    }

    /// Distance from `p` to the centerline polylines, computed independently in f64.
    fn oracle_distance_mm(tree: &AirwayTree, p: Vec3) -> f64 {
        let p = p.as_dvec3();
        let mut best = f64::INFINITY;
        for b in &tree.branches {
            for w in b.points_mm.windows(2) {
                let (a, c) = (w[0].as_dvec3(), w[1].as_dvec3());
                let d = c - a;
                let t = if d.length_squared() > 0.0 {
                    ((p - a).dot(d) / d.length_squared()).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                best = best.min(p.distance(a + d * t));
            }
        }
        best
    }

    #[test]
    fn hierarchy_equals_brute_force_exactly_on_random_points() {
        for (seed, count) in [(1, 1), (2, 5), (3, 300), (4, 2000)] {
            let tree = random_tree(seed, count);
            let index = CenterlineIndex::build(&tree);
            let mut rng = stream(seed, "test.airway.query.points", 0);
            for i in 0..2000 {
                // Mostly near the tree, some far away, some exactly on centerline points.
                let p = match i % 10 {
                    0 => random_point(&mut rng, 2000.0),
                    1 => {
                        let b = &tree.branches[rng.random_range(0..tree.branches.len())];
                        b.points_mm[rng.random_range(0..b.points_mm.len())]
                    }
                    _ => random_point(&mut rng, 120.0),
                };
                let fast = index.nearest(p);
                assert_eq!(fast, index.brute_force(p, None), "seed {seed} point {p}");
                let hit = fast.expect("finite point");
                let oracle = oracle_distance_mm(&tree, p);
                assert!(
                    (f64::from(hit.distance_mm) - oracle).abs() <= 1e-4 * (1.0 + oracle),
                    "seed {seed}: {} vs f64 {oracle}",
                    hit.distance_mm
                );
                for factor in [1.0, 1.25, 3.0] {
                    assert_eq!(
                        index.nearest_within_lumen(p, factor),
                        index.brute_force(p, Some(factor)),
                        "seed {seed} point {p} factor {factor}"
                    );
                }
            }
        }
    }

    #[test]
    fn hit_fields_describe_the_nearest_point() {
        let tree = small_tree();
        let index = CenterlineIndex::build(&tree);
        assert_eq!(index.segment_count(), 4 + 2 + 2 + 1 + 1);
        // RMB's second segment runs (-12, 2, -10) → (-25, 4, -20), radii 6.6 → 6.2. Step off it
        // perpendicularly at t = 0.25.
        let (a, c) = (Vec3::new(-12.0, 2.0, -10.0), Vec3::new(-25.0, 4.0, -20.0));
        let axis = (c - a).normalize();
        let side = axis.any_orthonormal_vector();
        let on = a + (c - a) * 0.25;
        let hit = index.nearest(on + side * 2.0).expect("finite");
        assert_eq!((hit.branch, hit.segment), (1, 1));
        assert!((hit.t - 0.25).abs() < 1e-5, "t {}", hit.t);
        assert!(hit.point_mm.distance(on) < 1e-4);
        assert!((hit.distance_mm - 2.0).abs() < 1e-4);
        assert!((hit.radius_mm - (6.6 - 0.4 * 0.25)).abs() < 1e-5);
        let first_len = Vec3::ZERO.distance(a);
        assert!((hit.along_mm - (first_len + 0.25 * a.distance(c))).abs() < 1e-4);
        assert!(hit.tangent.distance(axis) < 1e-6);
        // The last point's along equals the branch length.
        let end = index.nearest(c).expect("finite");
        assert_eq!(end.t, 1.0);
        assert_eq!(end.along_mm, tree.branches[1].length_mm());
    }

    #[test]
    fn ties_at_a_shared_joint_go_to_the_first_segment() {
        // (0, -10, 0) lies beyond the trachea's end and before both main bronchi's starts, so
        // all three clamp to the carina (t exactly 1 or 0) and tie at exactly 10 mm. The
        // trachea's last segment comes first in canonical order.
        let tree = small_tree();
        let index = CenterlineIndex::build(&tree);
        let p = Vec3::new(0.0, -10.0, 0.0);
        let hit = index.nearest(p).expect("finite");
        assert_eq!((hit.branch, hit.segment, hit.t), (0, 3, 1.0));
        assert_eq!(hit.distance_mm, 10.0);
        assert_eq!(hit.point_mm, Vec3::ZERO);
        let rmb = index
            .infos
            .iter()
            .position(|i| i.branch == 1)
            .expect("RMB segments");
        let (t, _, d2) = closest_on_segment(
            index
                .segments
                .iter()
                .find(|s| s.canonical as usize == rmb)
                .expect("indexed"),
            p,
        );
        assert_eq!(
            (t, d2),
            (0.0, 100.0),
            "the RMB's first segment ties exactly"
        );
    }

    #[test]
    fn zero_length_segments_and_non_finite_points() {
        let p0 = Vec3::new(1.0, 2.0, 3.0);
        let tree = AirwayTree {
            seed: 0,
            params: TreeParams::adult(),
            branches: vec![branch(
                0,
                None,
                None,
                vec![],
                0,
                1,
                None,
                vec![p0, p0, p0 + Vec3::Z * 10.0],
                vec![2.0, 2.0, 3.0],
            )],
        };
        let index = CenterlineIndex::build(&tree);
        let hit = index.nearest(p0 - Vec3::Z * 4.0).expect("finite");
        assert_eq!((hit.segment, hit.t), (0, 0.0));
        assert_eq!(hit.distance_mm, 4.0);
        assert_eq!(
            hit.tangent,
            Vec3::Z,
            "a zero-length segment takes the branch direction"
        );
        for bad in [Vec3::NAN, Vec3::new(0.0, f32::INFINITY, 0.0)] {
            assert_eq!(index.nearest(bad), None);
            assert_eq!(index.nearest_within_lumen(bad, 1.0), None);
        }
    }
}
