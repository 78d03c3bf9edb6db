//! BVH tests: layout invariants, agreement with brute force, exactness on analytic prisms.

use glam::Vec3;
use rand::Rng;

use super::shapes::{closed_cylinder, closed_cylinder_exit, tube_network, y_bifurcation};
use super::*;
use crate::mesh::TriMesh;
use crate::seed;

fn random_unit(rng: &mut impl Rng) -> Vec3 {
    loop {
        let v = Vec3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        if let Some(u) = v.try_normalize().filter(|_| v.length() <= 1.0) {
            return u;
        }
    }
}

/// The closest hit by testing every triangle (the reference for the BVH).
fn brute_force(mesh: &TriMesh, origin: Vec3, dir: Vec3, t_max: f32) -> Option<(f32, u32)> {
    let ray = triangle::WatertightRay::new(origin, dir);
    let mut best: Option<(f32, u32)> = None;
    for t in 0..mesh.triangle_count() {
        let [a, b, c] = mesh.triangle_positions(t);
        let limit = best.map_or(t_max, |b| b.0);
        if let Some(h) = ray.intersect(a, b, c, 0.0, limit) {
            best = Some((h.t, t as u32));
        }
    }
    best
}

#[test]
fn layout_is_gpu_plain() {
    assert_eq!(std::mem::size_of::<BvhNode>(), 32);
    assert_eq!(std::mem::size_of::<BvhTriangle>(), 48);
    assert_eq!(std::mem::align_of::<BvhNode>(), 4);
}

#[test]
fn tree_invariants_hold() {
    let mesh = tube_network(9.0, 60.0, 4, 24, 0.5);
    let bvh = Bvh::new(&mesh).expect("builds");
    assert_eq!(bvh.triangles.len(), mesh.triangle_count());
    // Every source triangle appears exactly once, with its corners.
    let mut seen = vec![false; mesh.triangle_count()];
    for t in &bvh.triangles {
        assert!(!seen[t.triangle as usize]);
        seen[t.triangle as usize] = true;
        let [a, b, c] = mesh.triangle_positions(t.triangle as usize);
        assert_eq!(
            [t.v0, t.v1, t.v2],
            [a.to_array(), b.to_array(), c.to_array()]
        );
    }
    assert!(seen.iter().all(|&s| s));
    // Children lie in their parents; leaves bound their triangles; every leaf range is covered
    // once.
    let mut covered = 0usize;
    let mut stack = vec![0usize];
    let inside = |n: &BvhNode, p: [f32; 3]| (0..3).all(|k| n.min[k] <= p[k] && p[k] <= n.max[k]);
    while let Some(i) = stack.pop() {
        let n = bvh.nodes[i];
        if n.is_leaf() {
            assert!(n.count <= 8);
            covered += n.count as usize;
            for t in &bvh.triangles[n.left_or_first as usize..(n.left_or_first + n.count) as usize]
            {
                assert!(inside(&n, t.v0) && inside(&n, t.v1) && inside(&n, t.v2));
            }
        } else {
            for c in [n.left_or_first as usize, n.left_or_first as usize + 1] {
                assert!(inside(&n, bvh.nodes[c].min) && inside(&n, bvh.nodes[c].max));
                stack.push(c);
            }
        }
    }
    assert_eq!(covered, mesh.triangle_count());
    assert!(bvh.depth <= MAX_DEPTH);
    // Deterministic build.
    assert_eq!(Bvh::new(&mesh).expect("builds"), bvh);
}

#[test]
fn intersect_agrees_with_brute_force() {
    let mesh = tube_network(9.0, 60.0, 4, 24, 0.5);
    let bvh = Bvh::new(&mesh).expect("builds");
    let (lo, hi) = bvh.bounds_mm();
    let mut rng = seed::stream(1, "test.raycast.brute", 0);
    let mut hits = 0;
    for _ in 0..4000 {
        let origin = Vec3::new(
            rng.random_range(lo.x..hi.x),
            rng.random_range(lo.y..hi.y),
            rng.random_range(lo.z..hi.z),
        );
        let dir = random_unit(&mut rng);
        let t_max = rng.random_range(10.0..200.0);
        let expected = brute_force(&mesh, origin, dir, t_max);
        let got = bvh.intersect(origin, dir, t_max);
        match (expected, got) {
            (None, None) => {}
            (Some((t, _)), Some(h)) => {
                hits += 1;
                // Same distance (the triangle may differ only on an exact tie).
                assert_eq!(t, h.t_mm);
                let [a, b, c] = mesh.triangle_positions(h.triangle as usize);
                let p = a * (1.0 - h.u - h.v) + b * h.u + c * h.v;
                assert!((p - (origin + dir * h.t_mm)).length() < 1e-3);
            }
            other => panic!("brute force and BVH disagree: {other:?}"),
        }
        assert_eq!(bvh.occluded(origin, dir, t_max), expected.is_some());
    }
    assert!(hits > 400, "{hits} hits: the test should exercise hits");
}

#[test]
fn cylinder_hits_are_exact() {
    let (r, len, seg) = (8.0, 60.0, 48);
    let mesh = closed_cylinder(r, len, seg, 30, 0);
    let bvh = Bvh::new(&mesh).expect("builds");
    let mut rng = seed::stream(1, "test.raycast.cylinder", 0);
    let mut worst = 0.0f64;
    for _ in 0..5000 {
        let a = rng.random_range(0.0..std::f32::consts::TAU);
        let rad = rng.random_range(0.0..0.9 * r);
        let origin = Vec3::new(
            rad * a.cos(),
            rad * a.sin(),
            rng.random_range(1.0..len - 1.0),
        );
        let dir = random_unit(&mut rng);
        let exact = closed_cylinder_exit(r, len, seg, origin, dir).expect("exits");
        let hit = bvh
            .intersect(origin, dir, 1e4)
            .expect("a closed cylinder is hit from inside");
        worst = worst.max((f64::from(hit.t_mm) - exact).abs());
        assert!(bvh.inside(origin));
    }
    assert!(worst < 1e-3, "worst error {worst} mm");
}

#[test]
fn inside_outside() {
    let mesh = closed_cylinder(5.0, 20.0, 16, 4, 0);
    let bvh = Bvh::new(&mesh).expect("builds");
    assert!(bvh.inside(Vec3::new(0.0, 0.0, 10.0)));
    assert!(bvh.inside(Vec3::new(4.0, 0.0, 0.5)));
    assert!(!bvh.inside(Vec3::new(6.0, 0.0, 10.0)));
    assert!(!bvh.inside(Vec3::new(0.0, 0.0, 21.0)));
    assert!(!bvh.inside(Vec3::new(0.0, 0.0, -0.5)));
    // On the axis, exactly through vertices of the cap fans: the vote still holds.
    assert!(bvh.inside(Vec3::new(0.0, 0.0, 0.001)));
}

#[test]
fn closest_point_agrees_with_brute_force() {
    let mesh = tube_network(9.0, 40.0, 3, 16, 0.5);
    let bvh = Bvh::new(&mesh).expect("builds");
    let (lo, hi) = bvh.bounds_mm();
    let mut rng = seed::stream(1, "test.raycast.closest", 0);
    for _ in 0..300 {
        let p = Vec3::new(
            rng.random_range(lo.x - 5.0..hi.x + 5.0),
            rng.random_range(lo.y - 5.0..hi.y + 5.0),
            rng.random_range(lo.z - 5.0..hi.z + 5.0),
        );
        let mut best = f32::INFINITY;
        for t in 0..mesh.triangle_count() {
            let [a, b, c] = mesh.triangle_positions(t);
            best = best.min(triangle::closest_point_on_triangle(p, a, b, c).distance(p));
        }
        let got = bvh.closest_point(p);
        assert!(
            (got.distance_mm - best).abs() < 1e-5,
            "{} vs {best}",
            got.distance_mm
        );
        assert!((got.point_mm.distance(p) - got.distance_mm).abs() < 1e-4);
        let [a, b, c] = mesh.triangle_positions(got.triangle as usize);
        let on = triangle::closest_point_on_triangle(got.point_mm, a, b, c);
        assert!(
            on.distance(got.point_mm) < 1e-4,
            "the point lies on its triangle"
        );
    }
}

#[test]
fn closest_point_on_cylinder_is_the_wall() {
    let mesh = closed_cylinder(5.0, 40.0, 64, 8, 0);
    let bvh = Bvh::new(&mesh).expect("builds");
    let cp = bvh.closest_point(Vec3::new(1.0, 0.0, 20.0));
    // A vertex sits at angle 0; the facet planes either side have normals at ±π/64 and apothem
    // R·cos(π/64), so the distance from (1, 0) is (R − 1)·cos(π/64), foot inside the facet.
    let expected = 4.0 * (std::f32::consts::PI / 64.0).cos();
    assert!((cp.distance_mm - expected).abs() < 1e-4, "{cp:?}");
}

#[test]
fn bad_meshes_are_rejected() {
    assert!(matches!(
        Bvh::new(&TriMesh::default()),
        Err(RaycastError::EmptyMesh)
    ));
    let mut mesh = closed_cylinder(1.0, 1.0, 3, 1, 0);
    mesh.triangles[2] = [0, 1, 999];
    let err = Bvh::new(&mesh).expect_err("bad index");
    assert!(err.to_string().contains("999"), "{err}");
    let mut mesh = closed_cylinder(1.0, 1.0, 3, 1, 0);
    mesh.positions_mm[1].y = f32::NAN;
    assert!(matches!(
        Bvh::new(&mesh),
        Err(RaycastError::NonFiniteVertex { vertex: 1, .. })
    ));
}

#[test]
fn degenerate_rays_miss() {
    let bvh = Bvh::new(&closed_cylinder(5.0, 20.0, 16, 4, 0)).expect("builds");
    let o = Vec3::new(0.0, 0.0, 10.0);
    assert!(bvh.intersect(o, Vec3::ZERO, 100.0).is_none());
    assert!(bvh.intersect(Vec3::NAN, Vec3::Z, 100.0).is_none());
    assert!(!bvh.occluded(o, Vec3::ZERO, 100.0));
    // Axis-aligned rays (zero direction components) still hit.
    for d in [Vec3::X, -Vec3::Y, Vec3::Z, -Vec3::Z] {
        assert!(bvh.intersect(o, d, 100.0).is_some(), "{d}");
    }
    // t_max and t_min limits.
    assert!(bvh.intersect(o, Vec3::Z, 9.9).is_none());
    let far = bvh.intersect_range(o, Vec3::Z, 0.0, 100.0).expect("hit");
    assert!((far.t_mm - 10.0).abs() < 1e-5);
    assert!(bvh.intersect_range(o, Vec3::Z, 10.5, 100.0).is_none());
}

#[test]
fn packets_match_single_rays() {
    let mesh = tube_network(9.0, 60.0, 4, 24, 0.5);
    let bvh = Bvh::new(&mesh).expect("builds");
    let mut rng = seed::stream(1, "test.raycast.packet", 0);
    for round in 0..200 {
        let origin = Vec3::new(
            rng.random_range(-3.0..3.0),
            rng.random_range(-3.0..3.0),
            rng.random_range(-70.0..-5.0),
        );
        // Alternate coherent (a narrow cone) and incoherent (any direction) packets.
        let axis = random_unit(&mut rng);
        let spread = if round % 2 == 0 { 0.05 } else { 2.0 };
        let n = 1 + round % PACKET_SIZE;
        let dirs: Vec<Vec3> = (0..n)
            .map(|i| {
                if i == 3 {
                    Vec3::ZERO // an invalid ray in the middle is skipped, not fatal
                } else {
                    (axis + random_unit(&mut rng) * spread).normalize_or_zero()
                }
            })
            .collect();
        let t_min: Vec<f32> = (0..n).map(|i| if i % 5 == 1 { 2.0 } else { 0.0 }).collect();
        let t_max: Vec<f32> = (0..n)
            .map(|i| if i % 4 == 2 { 15.0 } else { 500.0 })
            .collect();
        let mut hits = vec![None; n];
        bvh.intersect_packet(origin, &dirs, &t_min, &t_max, &mut hits);
        for i in 0..n {
            let single = bvh.intersect_range(origin, dirs[i], t_min[i], t_max[i]);
            assert_eq!(hits[i], single, "round {round} ray {i}");
        }
    }
}

/// `grow(adult, seed 7)` meshed at a coarse 1 mm voxel (seconds in the test profile), built
/// once: a real airway for the wide-versus-binary parity tests.
fn grown_mesh() -> &'static (TriMesh, Bvh) {
    static MESH: std::sync::OnceLock<(TriMesh, Bvh)> = std::sync::OnceLock::new();
    MESH.get_or_init(|| {
        let tree = crate::anatomy::grow(&crate::anatomy::TreeParams::adult(), 7)
            .expect("the adult preset grows");
        let params = crate::mesh::MeshParams {
            voxel_mm: 1.0,
            ..crate::mesh::MeshParams::default()
        };
        let mesh = crate::mesh::build(&tree, &params).expect("the grown tree meshes");
        let bvh = Bvh::new(&mesh).expect("builds");
        (mesh, bvh)
    })
}

/// Origins for parity rays: half inside the lumens (mesh vertices pulled 1 mm along their
/// inward normal, as a camera near the wall sees it), half anywhere in the box.
fn parity_origin(mesh: &TriMesh, bvh: &Bvh, rng: &mut impl Rng, i: usize) -> Vec3 {
    if i.is_multiple_of(2) {
        let v = rng.random_range(0..mesh.positions_mm.len());
        mesh.positions_mm[v] - mesh.normals[v] * rng.random_range(0.2..3.0)
    } else {
        let (lo, hi) = bvh.bounds_mm();
        Vec3::new(
            rng.random_range(lo.x..hi.x),
            rng.random_range(lo.y..hi.y),
            rng.random_range(lo.z..hi.z),
        )
    }
}

/// The wide traversal returns exactly the binary traversal's hit (t, triangle and barycentrics
/// bit for bit), single rays and packets, and the same crossing counts.
fn assert_wide_equals_binary(mesh: &TriMesh, bvh: &Bvh, label: &str, rays: usize) {
    let mut rng = seed::stream(1, label, 0);
    let mut hits = 0;
    for i in 0..rays {
        let origin = parity_origin(mesh, bvh, &mut rng, i);
        let dir = random_unit(&mut rng) * rng.random_range(0.5..2.0);
        let (t_min, t_max) = clip_range(i, &mut rng);
        let wide = bvh.intersect_range(origin, dir, t_min, t_max);
        let binary = bvh.intersect_range_binary(origin, dir, t_min, t_max);
        assert_eq!(wide, binary, "{label} ray {i}");
        hits += usize::from(wide.is_some());
        let any = bvh
            .intersect_range_binary(origin, dir, 0.0, t_max)
            .is_some();
        assert_eq!(bvh.occluded(origin, dir, t_max), any, "{label} ray {i}");
        if i.is_multiple_of(16) && mesh.triangle_count() < 20_000 {
            let ray = triangle::WatertightRay::new(origin, dir);
            let brute = (0..mesh.triangle_count())
                .filter(|&t| {
                    let [a, b, c] = mesh.triangle_positions(t);
                    ray.intersect(a, b, c, 0.0, f32::INFINITY).is_some()
                })
                .count();
            assert_eq!(
                bvh.crossings(origin, dir) as usize,
                brute,
                "{label} ray {i}"
            );
        }
    }
    assert!(
        hits > rays / 4,
        "{label}: {hits} hits of {rays}: the test should exercise hits"
    );
    // Packets: shared origins, coherent and incoherent directions, mixed clip ranges.
    for round in 0..rays / 16 {
        let origin = parity_origin(mesh, bvh, &mut rng, round);
        let axis = random_unit(&mut rng);
        let spread = if round.is_multiple_of(2) { 0.05 } else { 2.0 };
        let n = 1 + round % PACKET_SIZE;
        let dirs: Vec<Vec3> = (0..n)
            .map(|_| (axis + random_unit(&mut rng) * spread).normalize_or_zero())
            .collect();
        let t_min: Vec<f32> = (0..n).map(|i| if i % 5 == 1 { 2.0 } else { 0.1 }).collect();
        let t_max: Vec<f32> = (0..n)
            .map(|i| if i % 4 == 2 { 8.0 } else { 500.0 })
            .collect();
        let mut wide = vec![None; n];
        let mut binary = vec![None; n];
        let mut interval = vec![None; n];
        bvh.intersect_packet_wide(origin, &dirs, &t_min, &t_max, &mut wide);
        bvh.intersect_packet_binary(origin, &dirs, &t_min, &t_max, &mut binary);
        bvh.intersect_packet(origin, &dirs, &t_min, &t_max, &mut interval);
        assert_eq!(wide, binary, "{label} packet {round}");
        assert_eq!(interval, binary, "{label} packet {round}");
        for i in 0..n {
            let single = bvh.intersect_range_binary(origin, dirs[i], t_min[i], t_max[i]);
            assert_eq!(binary[i], single, "{label} packet {round} ray {i}");
        }
    }
}

#[test]
fn wide_tree_covers_every_leaf_once() {
    let mesh = tube_network(9.0, 60.0, 4, 24, 0.5);
    let bvh = Bvh::new(&mesh).expect("builds");
    // The wide leaves are exactly the binary leaves, with the same triangles in the same order;
    // every wide node is reached once and its children come after it (depth-first order); each
    // leaf's blocks are its own.
    type Leaf = (Vec<(u32, [[f32; 3]; 3])>, [f32; 3], [f32; 3]);
    let mut binary_leaves: Vec<Leaf> = bvh
        .nodes
        .iter()
        .filter(|n| n.is_leaf())
        .map(|n| {
            let tris =
                &bvh.triangles[n.left_or_first as usize..(n.left_or_first + n.count) as usize];
            let tris = tris
                .iter()
                .map(|t| (t.triangle, [t.v0, t.v1, t.v2]))
                .collect();
            (tris, n.min, n.max)
        })
        .collect();
    let mut block_users = vec![0u32; bvh.wide.blocks.len()];
    let mut wide_leaves = Vec::new();
    let mut reached = vec![0u32; bvh.wide.nodes.len()];
    let mut stack = vec![0usize];
    reached[0] = 1;
    while let Some(i) = stack.pop() {
        let node = &bvh.wide.nodes[i];
        for lane in 0..wide::WIDTH {
            if node.lo[0][lane] > node.hi[0][lane] {
                continue;
            }
            let lo = [node.lo[0][lane], node.lo[1][lane], node.lo[2][lane]];
            let hi = [node.hi[0][lane], node.hi[1][lane], node.hi[2][lane]];
            if node.count[lane] > 0 {
                let (first, count) = (node.child[lane], node.count[lane]);
                for j in 0..block::blocks_of(count) {
                    block_users[first as usize + j] += 1;
                }
                let tris = bvh
                    .wide
                    .leaf_triangles(first, count)
                    .map(|(t, a, b, c)| (t, [a.to_array(), b.to_array(), c.to_array()]))
                    .collect();
                wide_leaves.push((tris, lo, hi));
            } else {
                let c = node.child[lane] as usize;
                assert!(c > i, "depth-first order");
                reached[c] += 1;
                stack.push(c);
            }
        }
    }
    assert!(reached.iter().all(|&r| r == 1));
    assert!(
        block_users.iter().all(|&u| u == 1),
        "every block belongs to one leaf"
    );
    let key = |l: &Leaf| l.0[0].0;
    binary_leaves.sort_by_key(key);
    wide_leaves.sort_by_key(key);
    assert_eq!(wide_leaves, binary_leaves);
    // Each wide node absorbs at least one binary internal node.
    let internal = bvh.nodes.len() - binary_leaves.len();
    assert!(bvh.wide.nodes.len() <= internal);
}

#[test]
fn wide_equals_binary_on_analytic_meshes() {
    let shapes = [
        (
            "test.raycast.wide.network",
            tube_network(9.0, 60.0, 4, 24, 0.5),
        ),
        ("test.raycast.wide.y", y_bifurcation(6.0, 30.0, 16, 1.0)),
        (
            "test.raycast.wide.cylinder",
            closed_cylinder(5.0, 20.0, 16, 4, 0),
        ),
        ("test.raycast.wide.one", closed_cylinder(1.0, 1.0, 3, 1, 0)),
    ];
    for (label, mesh) in &shapes {
        let bvh = Bvh::new(mesh).expect("builds");
        assert_wide_equals_binary(mesh, &bvh, label, 3000);
    }
}

#[test]
fn wide_equals_binary_on_a_grown_airway() {
    let (mesh, bvh) = grown_mesh();
    assert_wide_equals_binary(mesh, bvh, "test.raycast.wide.grown", 4000);
}

#[test]
fn vector_node_test_equals_the_scalar_one() {
    use super::wide::{RayLanes, enter4, entered, slab4};
    use ::wide::f32x4;
    // Every node of a grown airway's wide tree against random rays, some with zero direction
    // components (the 0·∞ NaN of a slab boundary) and empty slots: the explicit-vector test
    // (`enter4`, the single-ray traversals) must give the scalar test's mask and entries.
    let (_, bvh) = grown_mesh();
    let mut rng = seed::stream(1, "test.raycast.enter4", 0);
    let nodes = &bvh.wide.nodes;
    for k in 0..20_000 {
        let node = &nodes[rng.random_range(0..nodes.len())];
        let mut dir = random_unit(&mut rng);
        if k % 3 == 0 {
            dir[(k / 3) % 3] = 0.0;
        }
        let lo = node.lo.map(|axis| axis[0]);
        let origin = if k % 2 == 0 {
            // On a slab plane of the first child, where 0·∞ arises.
            Vec3::from_array(lo)
        } else {
            Vec3::from_array(lo) + random_unit(&mut rng) * rng.random_range(0.0..30.0)
        };
        let inv_dir = dir.recip().to_array();
        let (t_min, t_max) = (rng.random_range(0.0..2.0), rng.random_range(2.0..200.0));
        let (near, far) = slab4(node, origin.to_array(), inv_dir, t_min, t_max);
        let mask = entered(node, &near, &far);
        let lanes = RayLanes::new(origin.to_array(), inv_dir);
        let (near4, mask4) = enter4(node, &lanes, f32x4::splat(t_min), t_max);
        assert_eq!(mask4, mask, "ray {k}: masks differ");
        let near4 = near4.to_array();
        for i in 0..4 {
            if mask & (1 << i) != 0 {
                assert_eq!(near4[i].to_bits(), near[i].to_bits(), "ray {k}, lane {i}");
            }
        }
    }
}

#[test]
fn wide_stack_is_sized_by_the_tree() {
    let (_, bvh) = grown_mesh();
    // An airway's wide tree is far shallower than `MAX_DEPTH`: its rays use the small stack.
    assert!(bvh.wide.levels >= 2 && bvh.wide.levels <= bvh.depth + 1);
    assert!(bvh.wide.stack_need() <= 64, "levels {}", bvh.wide.levels);
}

/// A fisheye wide enough that its rim pixels look more than [`MIN_GRID_Z`] off axis (so they
/// take the one-by-one path), and the default bronchoscope at two sizes, one not square.
fn primary_cameras() -> Vec<crate::camera::Camera> {
    use crate::camera::{Camera, CameraModel};
    let fisheye = Camera {
        model: CameraModel::Fisheye,
        width: 48,
        height: 48,
        fx: 12.0,
        fy: 12.0,
        cx: 23.5,
        cy: 23.5,
        distortion: vec![0.05, -0.01, 0.002, -0.0005],
        fps: 15.0,
        near_mm: 0.1,
        far_mm: 250.0,
    };
    let default = Camera::default_bronchoscope();
    vec![
        fisheye,
        default.scaled(64, 64).expect("scales"),
        default.scaled(120, 90).expect("scales"),
    ]
}

/// Every pixel of [`Bvh::primary_hits`] equals its single ray (t, triangle and barycentrics bit
/// for bit): cameras close to the wall (triangles across the near plane), anywhere in the box
/// (outside the lumen, looking at the outer wall), clipped by a near far plane.
#[test]
fn primary_hits_equal_single_rays_on_a_grown_airway() {
    let (mesh, bvh) = grown_mesh();
    let mut rng = seed::stream(1, "test.raycast.primary", 0);
    let mut loose = 0;
    let mut hit_pixels = 0;
    for camera in primary_cameras() {
        let rays = crate::camera::RayTable::new(&camera);
        let grid = PrimaryGrid::new(&rays.dirs_camera, camera.width as usize);
        loose += grid.loose_count();
        let mut hits = vec![None; grid.pixel_count()];
        for i in 0..24 {
            let origin = parity_origin(mesh, bvh, &mut rng, i);
            let axis = random_unit(&mut rng);
            let rotation = glam::Quat::from_axis_angle(axis, rng.random_range(0.0..6.2));
            let world_from_camera = glam::Mat3::from_quat(rotation);
            let near_mm = if i % 3 == 0 {
                1.5
            } else {
                camera.near_mm as f32
            };
            let far_mm = if i % 4 == 0 {
                12.0
            } else {
                camera.far_mm as f32
            };
            let view = PrimaryView {
                origin_mm: origin,
                world_from_camera,
                near_mm,
                far_mm,
            };
            bvh.primary_hits(&grid, &view, &mut hits);
            for (p, (&d, got)) in rays.dirs_camera.iter().zip(&hits).enumerate() {
                let want = (d.z > 0.0)
                    .then(|| {
                        let inv_z = 1.0 / d.z;
                        bvh.intersect_range(
                            origin,
                            world_from_camera * d,
                            near_mm * inv_z,
                            far_mm * inv_z,
                        )
                    })
                    .flatten();
                assert_eq!(
                    *got, want,
                    "{}×{} camera, pose {i} at {origin}, pixel {p}",
                    camera.width, camera.height
                );
                hit_pixels += usize::from(want.is_some());
            }
        }
    }
    assert!(loose > 0, "the fisheye's rim takes the one-by-one path");
    assert!(hit_pixels > 50_000, "only {hit_pixels} pixels hit anything");
}

/// Input the grid's bounds cannot be trusted with falls back to single rays, which miss.
#[test]
fn primary_hits_of_degenerate_input_are_the_single_rays() {
    let (_, bvh) = grown_mesh();
    let camera = crate::camera::Camera::default_bronchoscope()
        .scaled(16, 16)
        .expect("scales");
    let rays = crate::camera::RayTable::new(&camera);
    let grid = PrimaryGrid::new(&rays.dirs_camera, 16);
    let (lo, hi) = bvh.bounds_mm();
    let centre = (lo + hi) * 0.5;
    let n = grid.pixel_count();
    // A NaN eye, an infinite rotation, and a buffer too short (filled as far as it goes).
    for (origin, rotation, len) in [
        (Vec3::new(f32::NAN, 0.0, 0.0), glam::Mat3::IDENTITY, n),
        (
            centre,
            glam::Mat3::from_diagonal(Vec3::new(f32::INFINITY, 1.0, 1.0)),
            n,
        ),
        (centre, glam::Mat3::IDENTITY, 10),
    ] {
        let mut hits = vec![None; len];
        let view = PrimaryView {
            origin_mm: origin,
            world_from_camera: rotation,
            near_mm: 0.1,
            far_mm: 250.0,
        };
        bvh.primary_hits(&grid, &view, &mut hits);
        for (&d, got) in rays.dirs_camera.iter().zip(&hits) {
            let inv_z = 1.0 / d.z;
            assert_eq!(
                *got,
                bvh.intersect_range(origin, rotation * d, 0.1 * inv_z, 250.0 * inv_z)
            );
        }
    }
}

/// A test ray's clip range, ray `k` of a set: every third starts beyond the origin, every
/// fourth ends short of the far walls.
fn clip_range(k: usize, rng: &mut impl Rng) -> (f32, f32) {
    let t_min = if k.is_multiple_of(3) {
        rng.random_range(0.0..5.0)
    } else {
        0.0
    };
    let t_max = if k.is_multiple_of(4) {
        rng.random_range(1.0..30.0)
    } else {
        1e4
    };
    (t_min, t_max)
}

#[test]
fn rays_from_an_eye_cut_equal_rays_from_the_root() {
    // Many eyes (near the wall inside the lumens, anywhere in the box, outside it), each with
    // many rays and clip ranges: starting from the eye's cut must give the binary tree's hit,
    // bit for bit, as the root traversal does.
    let (mesh, bvh) = grown_mesh();
    let mut rng = seed::stream(1, "test.raycast.eye_cut", 0);
    let (_, hi) = bvh.bounds_mm();
    let (mut hits, mut opened) = (0, 0);
    for i in 0..300 {
        let eye = if i % 10 == 9 {
            // Outside the root's box: the cut is the root's lanes.
            hi + random_unit(&mut rng).abs() * rng.random_range(1.0..20.0)
        } else {
            parity_origin(mesh, bvh, &mut rng, i)
        };
        let mut cut = bvh.eye_cut(eye);
        assert!(cut.is_usable(), "eye {i} at {eye}");
        assert_eq!(cut.origin(), eye);
        opened += usize::from(cut.children() > 4);
        for k in 0..30 {
            let dir = random_unit(&mut rng) * rng.random_range(0.5..2.0);
            let (t_min, t_max) = clip_range(k, &mut rng);
            let binary = bvh.intersect_range_binary(eye, dir, t_min, t_max);
            let from_cut = bvh.intersect_from_eye(&mut cut, dir, t_min, t_max);
            assert_eq!(from_cut, binary, "eye {i} ray {k}");
            hits += usize::from(binary.is_some());
        }
    }
    // The test means something only if the eyes sit inside boxes and the rays hit walls.
    assert!(
        opened > 200,
        "{opened} of 300 cuts opened boxes around the eye"
    );
    assert!(hits > 2500, "{hits} of 9000 rays hit");
}

#[test]
fn an_eye_cut_of_a_non_finite_eye_is_unusable_and_hits_nothing() {
    let (_, bvh) = grown_mesh();
    for eye in [Vec3::NAN, Vec3::new(0.0, f32::INFINITY, 0.0)] {
        let mut cut = bvh.eye_cut(eye);
        assert!(!cut.is_usable());
        assert_eq!(cut.children(), 0);
        assert_eq!(bvh.intersect_from_eye(&mut cut, Vec3::Z, 0.0, 1e4), None);
    }
}

/// The grid's strip count follows the pool that builds it (three a thread); the hits do not,
/// whether the grid is used in its own pool or another.
#[test]
fn primary_hits_do_not_depend_on_the_strip_count() {
    let (mesh, bvh) = grown_mesh();
    let camera = crate::camera::Camera::default_bronchoscope()
        .scaled(96, 96)
        .expect("scales");
    let rays = crate::camera::RayTable::new(&camera);
    let pool = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("a pool")
    };
    let grids: Vec<PrimaryGrid> = [1, 3, 8]
        .into_iter()
        .map(|t| pool(t).install(|| PrimaryGrid::new(&rays.dirs_camera, 96)))
        .collect();
    let counts: Vec<usize> = grids.iter().map(PrimaryGrid::strip_count).collect();
    assert_eq!(counts, [3, 9, 24]);
    let mut rng = seed::stream(1, "test.raycast.primary_strips", 0);
    let mut seeing = 0;
    for i in 0..6 {
        let view = PrimaryView {
            origin_mm: parity_origin(mesh, bvh, &mut rng, i),
            world_from_camera: glam::Mat3::from_quat(glam::Quat::from_axis_angle(
                random_unit(&mut rng),
                rng.random_range(0.0..6.2),
            )),
            near_mm: camera.near_mm as f32,
            far_mm: camera.far_mm as f32,
        };
        let mut want = vec![None; grids[0].pixel_count()];
        pool(1).install(|| bvh.primary_hits(&grids[0], &view, &mut want));
        seeing += usize::from(want.iter().any(Option::is_some));
        for (grid, threads) in grids.iter().zip([2, 1, 4]) {
            let mut got = vec![None; grid.pixel_count()];
            pool(threads).install(|| bvh.primary_hits(grid, &view, &mut got));
            assert_eq!(
                got,
                want,
                "pose {i}, {} strips on {threads} threads",
                grid.strip_count()
            );
        }
    }
    assert!(seeing >= 3, "only {seeing} of 6 poses see the wall");
}

/// `batch` filled with `rays` random rays from `eye` (some with clip ranges, some pixels without
/// a ray, some zero or NaN directions); returns each ray's direction and range (`None` for a
/// pixel without a ray).
fn fill_batch(
    batch: &mut RayBatch,
    eye: Vec3,
    rays: usize,
    rng: &mut impl Rng,
) -> Vec<Option<(Vec3, f32, f32)>> {
    batch.reset(eye);
    (0..rays)
        .map(|k| {
            if k % 17 == 16 {
                assert_eq!(batch.push_none(), k);
                return None;
            }
            let dir = match k % 23 {
                21 => Vec3::ZERO,
                22 => Vec3::new(f32::NAN, 0.0, 1.0),
                // Axis-aligned: zero direction components on slab planes.
                20 => [Vec3::X, -Vec3::Y, Vec3::Z][k % 3],
                _ => random_unit(rng) * rng.random_range(0.5..2.0),
            };
            let (t_min, t_max) = clip_range(k, rng);
            assert_eq!(batch.push(dir, t_min, t_max), k);
            Some((dir, t_min, t_max))
        })
        .collect()
}

#[test]
fn batched_rays_equal_single_rays() {
    // Many eyes (near the wall inside the lumens, anywhere in the box, outside it), one batch
    // reused for all of them: every ray's hit must be the single-ray traversal's, bit for bit.
    let (mesh, bvh) = grown_mesh();
    let mut rng = seed::stream(1, "test.raycast.batch", 0);
    let (_, hi) = bvh.bounds_mm();
    let mut batch = RayBatch::new();
    let mut hits = 0;
    for i in 0..200 {
        let eye = if i % 10 == 9 {
            hi + random_unit(&mut rng).abs() * rng.random_range(1.0..20.0)
        } else {
            parity_origin(mesh, bvh, &mut rng, i)
        };
        let rays = fill_batch(&mut batch, eye, 1 + (i * 37) % 300, &mut rng);
        bvh.intersect_batch(&mut batch);
        assert_eq!(batch.len(), rays.len());
        for (k, ray) in rays.iter().enumerate() {
            let single = ray
                .and_then(|(dir, t_min, t_max)| bvh.intersect_range_binary(eye, dir, t_min, t_max));
            assert_eq!(batch.hit(k), single, "eye {i} ray {k}");
            hits += usize::from(single.is_some());
        }
        assert_eq!(batch.hit(rays.len()), None);
    }
    // The test means something only if most rays hit walls.
    assert!(hits > 10_000, "{hits} rays hit");
}

#[test]
fn batched_rays_equal_single_rays_on_analytic_meshes() {
    let mut rng = seed::stream(1, "test.raycast.batch.analytic", 0);
    let mut batch = RayBatch::new();
    for mesh in [
        closed_cylinder(5.0, 20.0, 32, 8, 0),
        y_bifurcation(4.0, 30.0, 24, 1.0),
        tube_network(9.0, 60.0, 4, 24, 0.5),
    ] {
        let bvh = Bvh::new(&mesh).expect("builds");
        let (lo, hi) = bvh.bounds_mm();
        for i in 0..20 {
            let eye = lo + (hi - lo) * Vec3::new(rng.random(), rng.random(), rng.random());
            let rays = fill_batch(&mut batch, eye, 257, &mut rng);
            bvh.intersect_batch(&mut batch);
            for (k, ray) in rays.iter().enumerate() {
                let single = ray.and_then(|(dir, t_min, t_max)| {
                    bvh.intersect_range_binary(eye, dir, t_min, t_max)
                });
                assert_eq!(batch.hit(k), single, "eye {i} ray {k}");
            }
        }
    }
}

#[test]
fn a_batch_whose_eye_the_cut_cannot_serve_casts_from_the_root() {
    // Thousands of large triangles around the origin: more leaf boxes hold the eye than a cut
    // can keep, so the batch falls back to single rays from the root.
    let mut rng = seed::stream(1, "test.raycast.batch.overflow", 0);
    let mut positions_mm = Vec::new();
    for _ in 0..3000 {
        let centre = random_unit(&mut rng) * rng.random_range(5.0..10.0);
        for _ in 0..3 {
            positions_mm.push(centre + random_unit(&mut rng) * 12.0);
        }
    }
    let n = positions_mm.len();
    let mesh = TriMesh {
        normals: vec![Vec3::Z; n],
        branch_ids: vec![0; n],
        surface_coords: vec![[0.0, 0.0]; n],
        triangles: (0..n as u32 / 3)
            .map(|t| [3 * t, 3 * t + 1, 3 * t + 2])
            .collect(),
        positions_mm,
    };
    let bvh = Bvh::new(&mesh).expect("builds");
    let eye = Vec3::new(0.1, -0.2, 0.3);
    assert!(!bvh.eye_cut(eye).is_usable());
    let mut batch = RayBatch::new();
    let rays = fill_batch(&mut batch, eye, 200, &mut rng);
    bvh.intersect_batch(&mut batch);
    let mut hits = 0;
    for (k, ray) in rays.iter().enumerate() {
        let single =
            ray.and_then(|(dir, t_min, t_max)| bvh.intersect_range_binary(eye, dir, t_min, t_max));
        assert_eq!(batch.hit(k), single, "ray {k}");
        hits += usize::from(single.is_some());
    }
    assert!(hits > 100, "{hits} of 200 rays hit");
}

#[test]
fn a_batch_from_a_non_finite_eye_hits_nothing() {
    let (_, bvh) = grown_mesh();
    let mut batch = RayBatch::new();
    for eye in [Vec3::NAN, Vec3::new(0.0, f32::INFINITY, 0.0)] {
        batch.reset(eye);
        batch.push(Vec3::Z, 0.0, 1e4);
        batch.push(-Vec3::X, 0.0, 1e4);
        bvh.intersect_batch(&mut batch);
        assert_eq!((batch.hit(0), batch.hit(1)), (None, None));
    }
    // An empty batch is fine too.
    batch.reset(Vec3::ZERO);
    assert!(batch.is_empty());
    bvh.intersect_batch(&mut batch);
}
