//! Topology and geometry checks of a triangle mesh: is it a closed, oriented 2-manifold whose
//! triangles face outwards, with no degenerate or intersecting triangles?
//!
//! [`check`] is linear-ish (a sort of the half-edges) and cheap enough to run on every mesh;
//! [`self_intersections`] hashes triangles into a uniform grid and tests nearby pairs, which is
//! slower, so it is a separate call.

use glam::{DVec3, Vec3};
use rayon::prelude::*;

use super::TriMesh;

/// What [`check`] found. A valid lumen mesh has every count of defects at zero, a single
/// component per connected airway tree and a positive volume.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TopologyReport {
    /// Number of vertices.
    pub vertices: usize,
    /// Number of triangles.
    pub triangles: usize,
    /// Number of distinct undirected edges.
    pub edges: usize,
    /// Edges used by exactly one triangle (holes).
    pub boundary_edges: usize,
    /// Edges used by more than two triangles.
    pub non_manifold_edges: usize,
    /// Edges whose two triangles run along them in the same direction (orientation flips).
    pub inconsistent_edges: usize,
    /// Vertices whose triangle fan is not a single closed cycle (pinch points).
    pub non_manifold_vertices: usize,
    /// Vertices no triangle uses.
    pub unreferenced_vertices: usize,
    /// Triangles with a repeated vertex index, a non-finite corner, or (near-)zero area
    /// (`|(b - a) × (c - a)| ≤ 1e-10 × longest edge²`).
    pub degenerate_triangles: usize,
    /// Triangles with an index past the vertex array.
    pub bad_indices: usize,
    /// Connected components (over shared vertices).
    pub components: usize,
    /// Euler characteristic V − E + F over the referenced vertices.
    pub euler_characteristic: i64,
    /// Signed enclosed volume, mm³: positive when the triangles face outwards.
    pub signed_volume_mm3: f64,
}

impl TopologyReport {
    /// Every edge has exactly two triangles running along it in opposite directions and every
    /// vertex fan is one cycle: a closed, consistently oriented 2-manifold.
    pub fn is_closed_oriented_manifold(&self) -> bool {
        self.bad_indices == 0
            && self.boundary_edges == 0
            && self.non_manifold_edges == 0
            && self.inconsistent_edges == 0
            && self.non_manifold_vertices == 0
    }

    /// Closed oriented manifold, outward wound (positive volume), no degenerate triangles and no
    /// unused vertices.
    pub fn is_valid(&self) -> bool {
        self.is_closed_oriented_manifold()
            && self.degenerate_triangles == 0
            && self.unreferenced_vertices == 0
            && self.signed_volume_mm3 > 0.0
            && self.triangles > 0
    }

    /// Genus of a closed single-component surface, `(2 − χ) / 2`; `None` otherwise.
    pub fn genus(&self) -> Option<i64> {
        (self.components == 1 && self.is_closed_oriented_manifold())
            .then(|| (2 - self.euler_characteristic) / 2)
    }
}

/// Checks watertightness, edge and vertex manifoldness, orientation, degeneracy and winding.
pub fn check(mesh: &TriMesh) -> TopologyReport {
    let nv = mesh.positions_mm.len();
    let mut report = TopologyReport {
        vertices: nv,
        triangles: mesh.triangles.len(),
        ..TopologyReport::default()
    };
    let valid: Vec<[u32; 3]> = mesh
        .triangles
        .iter()
        .copied()
        .filter(|t| t.iter().all(|&i| (i as usize) < nv))
        .collect();
    report.bad_indices = mesh.triangles.len() - valid.len();
    if nv >= 1 << 31 {
        // Half-edge keys pack two 31-bit indices; a mesh this large is out of scope.
        report.bad_indices = mesh.triangles.len();
        return report;
    }

    // Half-edges as (min << 33 | max << 1 | reversed): sorting groups each undirected edge.
    let mut half: Vec<u64> = valid
        .par_iter()
        .flat_map_iter(|t| {
            [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])]
                .into_iter()
                .map(|(a, b)| {
                    let (lo, hi, rev) = if a < b { (a, b, 0) } else { (b, a, 1) };
                    (u64::from(lo) << 33) | (u64::from(hi) << 1) | rev
                })
        })
        .collect();
    half.par_sort_unstable();
    let mut i = 0;
    while i < half.len() {
        let edge = half[i] >> 1;
        let mut j = i;
        let mut forward = 0;
        while j < half.len() && half[j] >> 1 == edge {
            forward += usize::from(half[j] & 1 == 0);
            j += 1;
        }
        let n = j - i;
        report.edges += 1;
        match n {
            1 => report.boundary_edges += 1,
            2 if forward != 1 => report.inconsistent_edges += 1,
            2 => {}
            _ => report.non_manifold_edges += 1,
        }
        i = j;
    }

    // Vertex fans: at corner a of (a, b, c) the link edge runs b → c.
    let mut count = vec![0u32; nv + 1];
    for t in &valid {
        for &v in t {
            count[v as usize + 1] += 1;
        }
    }
    for v in 0..nv {
        count[v + 1] += count[v];
    }
    let start = count.clone();
    let mut fill = count;
    let mut link = vec![(0u32, 0u32); valid.len() * 3];
    for t in &valid {
        for k in 0..3 {
            let v = t[k] as usize;
            link[fill[v] as usize] = (t[(k + 1) % 3], t[(k + 2) % 3]);
            fill[v] += 1;
        }
    }
    report.unreferenced_vertices = (0..nv).filter(|&v| start[v] == start[v + 1]).count();
    report.non_manifold_vertices = (0..nv)
        .into_par_iter()
        .filter(|&v| {
            let fan = &link[start[v] as usize..start[v + 1] as usize];
            !fan.is_empty() && !is_single_cycle(fan)
        })
        .count();

    // Components by union-find over triangle corners.
    let mut parent: Vec<u32> = (0..nv as u32).collect();
    fn find(parent: &mut [u32], mut x: u32) -> u32 {
        while parent[x as usize] != x {
            parent[x as usize] = parent[parent[x as usize] as usize];
            x = parent[x as usize];
        }
        x
    }
    for t in &valid {
        let a = find(&mut parent, t[0]);
        for &o in &t[1..] {
            let b = find(&mut parent, o);
            if a != b {
                let (lo, hi) = if a < b { (a, b) } else { (b, a) };
                parent[hi as usize] = lo;
            }
        }
    }
    report.components = (0..nv as u32)
        .filter(|&v| start[v as usize] != start[v as usize + 1] && find(&mut parent, v) == v)
        .count();
    let referenced = nv - report.unreferenced_vertices;
    report.euler_characteristic = referenced as i64 - report.edges as i64 + valid.len() as i64;

    // Degeneracy and signed volume (f64, about the centroid for precision).
    let centroid = if nv > 0 {
        mesh.positions_mm
            .iter()
            .map(|p| p.as_dvec3())
            .sum::<DVec3>()
            / nv as f64
    } else {
        DVec3::ZERO
    };
    let (degenerate, volume) = valid
        .par_iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| mesh.positions_mm[i as usize].as_dvec3() - centroid);
            let finite = a.is_finite() && b.is_finite() && c.is_finite();
            let cross = (b - a).cross(c - a).length();
            let longest = (b - a)
                .length_squared()
                .max((c - b).length_squared())
                .max((a - c).length_squared());
            let repeated = t[0] == t[1] || t[1] == t[2] || t[2] == t[0];
            let deg = repeated || !finite || cross <= 1e-10 * longest;
            (
                usize::from(deg),
                if finite { a.dot(b.cross(c)) / 6.0 } else { 0.0 },
            )
        })
        .reduce(|| (0, 0.0), |x, y| (x.0 + y.0, x.1 + y.1));
    report.degenerate_triangles = degenerate;
    report.signed_volume_mm3 = volume;
    report
}

/// True when the link edges `from → to` form exactly one cycle covering them all.
fn is_single_cycle(fan: &[(u32, u32)]) -> bool {
    let (first, mut cur) = fan[0];
    let mut steps = 1;
    while cur != first {
        let mut next = fan.iter().filter(|e| e.0 == cur);
        let (Some(e), None) = (next.next(), next.next()) else {
            return false;
        };
        cur = e.1;
        steps += 1;
        if steps > fan.len() {
            return false;
        }
    }
    steps == fan.len()
}

/// Pairs of triangles that intersect other than along the edges and corners they share:
/// crossing triangles, fold-overs across a shared edge, and duplicates. Up to `limit` pairs
/// `(i, j)` with `i < j`, sorted. Triangles are hashed into a uniform grid of cells about twice
/// the typical triangle size; each pair is tested once, in the cell holding the low corner of
/// the overlap of their bounding boxes.
pub fn self_intersections(mesh: &TriMesh, limit: usize) -> Vec<(u32, u32)> {
    let nv = mesh.positions_mm.len();
    let tris: Vec<(u32, [u32; 3])> = mesh
        .triangles
        .iter()
        .enumerate()
        .filter(|(_, t)| t.iter().all(|&i| (i as usize) < nv))
        .map(|(i, t)| (i as u32, *t))
        .collect();
    if tris.len() < 2 {
        return Vec::new();
    }
    let bbox = |t: &[u32; 3]| {
        let [a, b, c] = t.map(|i| mesh.positions_mm[i as usize]);
        (a.min(b).min(c), a.max(b).max(c))
    };
    let mut extents: Vec<f32> = tris
        .iter()
        .map(|(_, t)| {
            let (lo, hi) = bbox(t);
            (hi - lo).max_element()
        })
        .collect();
    extents.sort_unstable_by(f32::total_cmp);
    let cell = (2.0 * extents[extents.len() / 2]).max(1e-6);
    let cell_of = |p: Vec3| (p / cell).floor().as_ivec3();
    let key = |c: glam::IVec3| -> u64 {
        let f = |v: i32| (i64::from(v) + (1 << 20)) as u64 & 0x1f_ffff;
        (f(c.x) << 42) | (f(c.y) << 21) | f(c.z)
    };
    let mut entries: Vec<(u64, u32)> = tris
        .par_iter()
        .enumerate()
        .flat_map_iter(|(k, (_, t))| {
            let (lo, hi) = bbox(t);
            let (c0, c1) = (cell_of(lo), cell_of(hi));
            let mut out = Vec::new();
            for x in c0.x..=c1.x {
                for y in c0.y..=c1.y {
                    for z in c0.z..=c1.z {
                        out.push((key(glam::IVec3::new(x, y, z)), k as u32));
                    }
                }
            }
            out
        })
        .collect();
    entries.par_sort_unstable();
    let mut groups = Vec::new();
    let mut i = 0;
    while i < entries.len() {
        let mut j = i;
        while j < entries.len() && entries[j].0 == entries[i].0 {
            j += 1;
        }
        if j - i > 1 {
            groups.push((i, j));
        }
        i = j;
    }
    let mut hits: Vec<(u32, u32)> = groups
        .par_iter()
        .flat_map_iter(|&(g0, g1)| {
            let cell_key = entries[g0].0;
            let members = &entries[g0..g1];
            let mut out = Vec::new();
            for (x, &(_, ka)) in members.iter().enumerate() {
                let (ia, ta) = tris[ka as usize];
                let (la, ha) = bbox(&ta);
                for &(_, kb) in &members[x + 1..] {
                    let (ib, tb) = tris[kb as usize];
                    let (lb, hb) = bbox(&tb);
                    if la.cmpgt(hb).any() || lb.cmpgt(ha).any() {
                        continue;
                    }
                    if key(cell_of(la.max(lb))) != cell_key {
                        continue;
                    }
                    if triangles_intersect(mesh, ta, tb) {
                        out.push((ia.min(ib), ia.max(ib)));
                    }
                }
            }
            out
        })
        .collect();
    hits.sort_unstable();
    hits.dedup();
    hits.truncate(limit);
    hits
}

/// Whether two triangles of the same mesh intersect beyond their shared vertices and edges.
fn triangles_intersect(mesh: &TriMesh, ta: [u32; 3], tb: [u32; 3]) -> bool {
    let shared: Vec<(usize, usize)> = (0..3)
        .flat_map(|i| (0..3).map(move |j| (i, j)))
        .filter(|&(i, j)| ta[i] == tb[j])
        .collect();
    let pa = ta.map(|i| mesh.positions_mm[i as usize].as_dvec3());
    let pb = tb.map(|i| mesh.positions_mm[i as usize].as_dvec3());
    let scale = pa
        .iter()
        .chain(&pb)
        .map(|p| (*p - pa[0]).length())
        .fold(0.0, f64::max)
        .max(1e-12);
    let eps = 1e-9 * scale;
    match shared.len() {
        0 => {
            (0..3).any(|i| segment_hits_triangle(pa[i], pa[(i + 1) % 3], pb, eps))
                || (0..3).any(|i| segment_hits_triangle(pb[i], pb[(i + 1) % 3], pa, eps))
        }
        1 => {
            // Only the edges opposite the shared corner can cross the other triangle.
            let (i, j) = shared[0];
            segment_hits_triangle(pa[(i + 1) % 3], pa[(i + 2) % 3], pb, eps)
                || segment_hits_triangle(pb[(j + 1) % 3], pb[(j + 2) % 3], pa, eps)
        }
        2 => {
            // A fold-over: coplanar, with both opposite corners on the same side of the edge.
            let i_opp = (0..3)
                .find(|&i| shared.iter().all(|s| s.0 != i))
                .unwrap_or(0);
            let j_opp = (0..3)
                .find(|&j| shared.iter().all(|s| s.1 != j))
                .unwrap_or(0);
            let (e0, e1) = (pa[shared[0].0], pa[shared[1].0]);
            let n = (e1 - e0).cross(pa[i_opp] - e0);
            let off_plane = n.normalize_or_zero().dot(pb[j_opp] - e0).abs();
            let same_side = n.dot((e1 - e0).cross(pb[j_opp] - e0)) > 0.0;
            off_plane <= eps * 10.0 && same_side
        }
        _ => true,
    }
}

/// Whether segment `p`–`q` passes through the interior of triangle `t` (strictly, by `eps`).
fn segment_hits_triangle(p: DVec3, q: DVec3, t: [DVec3; 3], eps: f64) -> bool {
    let n = (t[1] - t[0]).cross(t[2] - t[0]);
    let nl = n.length();
    if nl <= 0.0 {
        return false;
    }
    let nu = n / nl;
    let dp = nu.dot(p - t[0]);
    let dq = nu.dot(q - t[0]);
    if (dp > eps && dq > eps) || (dp < -eps && dq < -eps) {
        return false;
    }
    if dp.abs() <= eps && dq.abs() <= eps {
        // Coplanar: crossing edges in the plane.
        return (0..3).any(|i| segments_cross_2d(p, q, t[i], t[(i + 1) % 3], nu, eps));
    }
    let s = dp / (dp - dq);
    if s <= 0.0 || s >= 1.0 {
        return false;
    }
    let x = p + (q - p) * s;
    // Barycentric inside test with a strict margin.
    (0..3).all(|i| {
        let a = t[i];
        let b = t[(i + 1) % 3];
        nu.dot((b - a).cross(x - a)) > eps * (b - a).length()
    })
}

/// Whether two coplanar segments cross at interior points of both.
fn segments_cross_2d(a: DVec3, b: DVec3, c: DVec3, d: DVec3, n: DVec3, eps: f64) -> bool {
    let side = |p: DVec3, q: DVec3, r: DVec3| n.dot((q - p).cross(r - p));
    let (d1, d2) = (side(a, b, c), side(a, b, d));
    let (d3, d4) = (side(c, d, a), side(c, d, b));
    let e = eps * eps;
    ((d1 > e && d2 < -e) || (d1 < -e && d2 > e)) && ((d3 > e && d4 < -e) || (d3 < -e && d4 > e))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A unit tetrahedron wound outwards.
    fn tetra() -> TriMesh {
        TriMesh {
            positions_mm: vec![Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::Z],
            triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
            ..TriMesh::default()
        }
    }

    #[test]
    fn a_tetrahedron_is_a_valid_sphere() {
        let r = check(&tetra());
        assert!(r.is_valid(), "{r:?}");
        assert_eq!(r.euler_characteristic, 2);
        assert_eq!(r.genus(), Some(0));
        assert!((r.signed_volume_mm3 - 1.0 / 6.0).abs() < 1e-9);
        assert!(self_intersections(&tetra(), 10).is_empty());
    }

    #[test]
    fn defects_are_counted() {
        let mut m = tetra();
        m.triangles.pop();
        let r = check(&m);
        assert_eq!(r.boundary_edges, 3);
        assert!(!r.is_valid());

        let mut m = tetra();
        m.triangles[0] = [0, 1, 2];
        let r = check(&m);
        assert_eq!(r.inconsistent_edges, 3);

        let mut m = tetra();
        for t in &mut m.triangles {
            t.swap(1, 2);
        }
        let r = check(&m);
        assert!(r.is_closed_oriented_manifold());
        assert!(r.signed_volume_mm3 < 0.0 && !r.is_valid());

        // Two tetrahedra sharing one corner: edge-manifold but a pinched vertex.
        let mut m = tetra();
        m.positions_mm.extend([-Vec3::X, -Vec3::Y, -Vec3::Z]);
        m.triangles
            .extend([[0, 4, 5], [0, 6, 4], [0, 5, 6], [4, 6, 5]]);
        let r = check(&m);
        assert_eq!(r.non_manifold_vertices, 1, "{r:?}");
        assert_eq!(r.components, 1);

        let mut m = tetra();
        m.positions_mm[3] = Vec3::new(0.5, 0.5, 0.0);
        assert_eq!(check(&m).degenerate_triangles, 1);
    }

    #[test]
    fn crossing_triangles_are_found() {
        // Two disjoint tetrahedra, then one moved into the other.
        let mut m = tetra();
        let far = tetra();
        let base = m.positions_mm.len() as u32;
        m.positions_mm
            .extend(far.positions_mm.iter().map(|p| *p + Vec3::splat(5.0)));
        m.triangles
            .extend(far.triangles.iter().map(|t| t.map(|i| i + base)));
        assert!(self_intersections(&m, 10).is_empty());
        for p in &mut m.positions_mm[base as usize..] {
            *p -= Vec3::splat(5.0) - Vec3::splat(0.2);
        }
        assert!(!self_intersections(&m, 10).is_empty());
    }
}
