//! Tests of the whole meshing path on hand-built trees whose answers are known: a straight tube,
//! a Y bifurcation and a small three-level tree with trachea and main bronchi.

use std::f32::consts::PI;

use glam::Vec3;

use super::topology::{check, self_intersections};
use super::*;
use crate::anatomy::{AirwayTree, Branch, TreeParams};

fn branch(
    id: u32,
    name: Option<&str>,
    parent: Option<u32>,
    children: Vec<u32>,
    generation: u32,
    points_mm: Vec<Vec3>,
    radii_mm: Vec<f32>,
) -> Branch {
    Branch {
        id,
        name: name.map(str::to_owned),
        parent,
        horsfield_order: if children.is_empty() { 1 } else { 2 },
        children,
        generation,
        lobe: None,
        points_mm,
        radii_mm,
    }
}

fn tree(branches: Vec<Branch>) -> AirwayTree {
    AirwayTree {
        seed: 7,
        params: TreeParams::adult(),
        branches,
    }
}

/// Points from `a` to `b`, `n` of them, evenly spaced.
fn line(a: Vec3, b: Vec3, n: usize) -> Vec<Vec3> {
    (0..n)
        .map(|i| a.lerp(b, i as f32 / (n - 1) as f32))
        .collect()
}

/// A straight tube of radius 2 mm from z = 10 to z = −10 (a distal generation: no rings).
fn straight_tube() -> AirwayTree {
    let pts = line(Vec3::new(0.0, 0.0, 10.0), Vec3::new(0.0, 0.0, -10.0), 5);
    tree(vec![branch(0, None, None, vec![], 3, pts, vec![2.0; 5])])
}

/// A parent tube down the z axis splitting into two daughters at ±35° in the x–z plane.
fn y_bifurcation() -> AirwayTree {
    let parent = line(Vec3::new(0.0, 0.0, 20.0), Vec3::ZERO, 3);
    let dir = |s: f32| Vec3::new(s * 35f32.to_radians().sin(), 0.0, -35f32.to_radians().cos());
    let c1 = line(Vec3::ZERO, dir(1.0) * 12.0, 4);
    let c2 = line(Vec3::ZERO, dir(-1.0) * 12.0, 4);
    tree(vec![
        branch(0, None, None, vec![1, 2], 2, parent, vec![3.0; 3]),
        branch(1, None, Some(0), vec![], 3, c1, vec![2.3, 2.25, 2.2, 2.1]),
        branch(2, None, Some(0), vec![], 3, c2, vec![2.3, 2.25, 2.2, 2.1]),
    ])
}

/// Trachea, RMB and LMB with cartilage rings, each main bronchus splitting once more.
fn three_level() -> AirwayTree {
    let dir = |deg: f32, side: f32| {
        Vec3::new(side * deg.to_radians().sin(), 0.0, -deg.to_radians().cos())
    };
    // Right is −x in LPS.
    let rmb_end = dir(25.0, -1.0) * 20.0;
    let lmb_end = dir(45.0, 1.0) * 35.0;
    let child = |from: Vec3, heading: Vec3| line(from, from + heading.normalize() * 12.0, 4);
    let tilt = |d: Vec3, dx: f32| (d + Vec3::new(dx, 0.0, 0.0)).normalize();
    tree(vec![
        branch(
            0,
            Some("Trachea"),
            None,
            vec![1, 2],
            0,
            line(Vec3::new(0.0, 0.0, 50.0), Vec3::ZERO, 6),
            vec![8.0, 8.0, 7.9, 7.8, 7.8, 7.7],
        ),
        branch(
            1,
            Some("RMB"),
            Some(0),
            vec![3, 4],
            1,
            line(Vec3::ZERO, rmb_end, 4),
            vec![6.0, 5.9, 5.7, 5.5],
        ),
        branch(
            2,
            Some("LMB"),
            Some(0),
            vec![5, 6],
            1,
            line(Vec3::ZERO, lmb_end, 6),
            vec![5.0, 5.0, 4.9, 4.9, 4.8, 4.8],
        ),
        branch(
            3,
            None,
            Some(1),
            vec![],
            2,
            child(rmb_end, tilt(dir(25.0, -1.0), -0.6)),
            vec![3.6, 3.5, 3.5, 3.4],
        ),
        branch(
            4,
            None,
            Some(1),
            vec![],
            2,
            child(rmb_end, tilt(dir(25.0, -1.0), 0.6)),
            vec![3.6, 3.5, 3.5, 3.4],
        ),
        branch(
            5,
            None,
            Some(2),
            vec![],
            2,
            child(lmb_end, tilt(dir(45.0, 1.0), -0.6)),
            vec![3.2, 3.1, 3.1, 3.0],
        ),
        branch(
            6,
            None,
            Some(2),
            vec![],
            2,
            child(lmb_end, tilt(dir(45.0, 1.0), 0.6)),
            vec![3.2, 3.1, 3.1, 3.0],
        ),
    ])
}

fn assert_valid(mesh: &TriMesh, what: &str) -> topology::TopologyReport {
    let r = check(mesh);
    assert!(r.is_valid(), "{what}: {r:?}");
    assert_eq!(mesh.normals.len(), mesh.vertex_count(), "{what}");
    assert_eq!(mesh.branch_ids.len(), mesh.vertex_count(), "{what}");
    assert_eq!(mesh.surface_coords.len(), mesh.vertex_count(), "{what}");
    r
}

/// Closest point of triangle `t` to `p` (Ericson, Real-Time Collision Detection 5.1.5).
fn closest_on_triangle(p: Vec3, [a, b, c]: [Vec3; 3]) -> Vec3 {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(ap), ac.dot(ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(bp), ac.dot(bp));
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(cp), ac.dot(cp));
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    a + ab * (vb * denom) + ac * (vc * denom)
}

fn distance_to_mesh(mesh: &TriMesh, p: Vec3) -> f32 {
    (0..mesh.triangle_count())
        .map(|t| closest_on_triangle(p, mesh.triangle_positions(t)).distance(p))
        .fold(f32::INFINITY, f32::min)
}

/// Every centerline point has the ball of 0.6 × its radius inside the lumen: checked with the
/// field along 98 directions (every 1/4 voxel out to 0.6 r) and against the mesh triangles.
fn assert_centerline_inside(t: &AirwayTree, params: &MeshParams, mesh: &TriMesh) {
    let field = LumenField::new(t, params).expect("field");
    let dirs: Vec<Vec3> = (0..98)
        .map(|i| {
            // Fibonacci sphere.
            let z = 1.0 - 2.0 * (i as f32 + 0.5) / 98.0;
            let phi = i as f32 * PI * (3.0 - 5f32.sqrt());
            let s = (1.0 - z * z).sqrt();
            Vec3::new(s * phi.cos(), s * phi.sin(), z)
        })
        .collect();
    for b in &t.branches {
        for (&c, &r) in b.points_mm.iter().zip(&b.radii_mm) {
            let steps = (0.6 * r / (0.25 * params.voxel_mm)).ceil() as usize;
            for d in &dirs {
                for k in 0..=steps {
                    let q = c + *d * (0.6 * r * k as f32 / steps as f32);
                    let v = field.value_mm(q);
                    assert!(v < 0.0, "branch {} point {c}: field {v} at {q}", b.id);
                }
            }
            let dist = distance_to_mesh(mesh, c);
            assert!(
                dist >= 0.6 * r,
                "branch {} point {c}: wall at {dist} < 0.6 × {r}",
                b.id
            );
        }
    }
}

fn smooth_params() -> MeshParams {
    MeshParams {
        mucosa_amplitude_mm: 0.0,
        ..MeshParams::default()
    }
}

#[test]
fn straight_tube_vertices_lie_at_the_radius() {
    let t = straight_tube();
    let params = smooth_params();
    let mesh = build(&t, &params).expect("mesh");
    let r = assert_valid(&mesh, "tube");
    assert_eq!(r.components, 1);
    assert_eq!(r.genus(), Some(0));
    let h = params.voxel_mm;
    // Linear interpolation along grid edges: the error is second order, a tenth of a voxel at
    // the doubly curved caps.
    let tol = 0.1 * h;
    for (i, p) in mesh.positions_mm.iter().enumerate() {
        let d = if p.z.abs() <= 10.0 {
            Vec3::new(p.x, p.y, 0.0).length() - 2.0
        } else {
            p.distance(Vec3::new(0.0, 0.0, 10f32.copysign(p.z))) - 2.0
        };
        assert!(d.abs() <= tol, "vertex {p} is {d} mm off the tube");
        // Outward normals: radial on the side, away from the end centre on the caps.
        let radial = if p.z.abs() <= 10.0 {
            Vec3::new(p.x, p.y, 0.0).normalize()
        } else {
            (*p - Vec3::new(0.0, 0.0, 10f32.copysign(p.z))).normalize()
        };
        assert!(mesh.normals[i].dot(radial) > 0.99, "normal at {p}");
        assert_eq!(mesh.branch_ids[i], 0);
        let [along, around] = mesh.surface_coords[i];
        assert!((0.0..=20.0).contains(&along), "along {along}");
        assert!((0.0..2.0 * PI).contains(&around), "around {around}");
        if p.z.abs() < 9.0 {
            assert!(
                (along - (10.0 - p.z)).abs() < 1e-3,
                "along {along} at z {}",
                p.z
            );
        }
    }
    // Volume of a capsule: to 1 % straight from the grid, and to the simplification's chords
    // (at most 2 × its tolerance over the radius) after it.
    let capsule = PI * 4.0 * 20.0 + 4.0 / 3.0 * PI * 8.0;
    let rel = (r.signed_volume_mm3 as f32 - capsule).abs() / capsule;
    assert!(
        rel < 2.0 * params.simplify_error_fraction,
        "volume {} vs {capsule}",
        r.signed_volume_mm3
    );
    let unsimplified = MeshParams {
        simplify_error_fraction: 0.0,
        ..params.clone()
    };
    let full = build(&t, &unsimplified).expect("mesh");
    let r_full = assert_valid(&full, "tube, not simplified");
    let rel = (r_full.signed_volume_mm3 as f32 - capsule).abs() / capsule;
    assert!(
        rel < 0.01,
        "volume {} vs {capsule}",
        r_full.signed_volume_mm3
    );
    assert!(full.triangle_count() > mesh.triangle_count());
    // Outward triangles agree with the field normals.
    for t in 0..mesh.triangle_count() {
        let [a, b, c] = mesh.triangle_positions(t);
        let n = (b - a).cross(c - a);
        let [i, _, _] = mesh.triangles[t];
        assert!(
            n.dot(mesh.normals[i as usize]) > 0.0,
            "triangle {t} faces inwards"
        );
    }
    assert!(self_intersections(&mesh, 10).is_empty());
}

#[test]
fn around_angle_turns_once_around_the_tube() {
    let t = straight_tube();
    let mesh = build(&t, &smooth_params()).expect("mesh");
    // Reference direction: posterior (+y) projected; the angle grows right-handed about the
    // branch direction (−z), so +y is 0 and +x (left) is a quarter turn... or three quarters.
    for (p, uv) in mesh.positions_mm.iter().zip(&mesh.surface_coords) {
        if p.z.abs() > 9.0 {
            continue;
        }
        let axis = Vec3::NEG_Z;
        let u = Vec3::Y;
        let v = axis.cross(u);
        let mut expect = p.dot(v).atan2(p.dot(u));
        if expect < 0.0 {
            expect += 2.0 * PI;
        }
        let diff = (uv[1] - expect).abs();
        assert!(
            diff < 1e-3 || (diff - 2.0 * PI).abs() < 1e-3,
            "{uv:?} vs {expect} at {p}"
        );
    }
}

#[test]
fn y_bifurcation_is_one_closed_sphere() {
    let t = y_bifurcation();
    let params = MeshParams::default();
    let (mesh, stats) = build_with_stats(&t, &params).expect("mesh");
    let r = assert_valid(&mesh, "Y");
    assert_eq!(r.components, 1, "{r:?}");
    assert_eq!(r.euler_characteristic, 2, "{r:?}");
    assert!(self_intersections(&mesh, 10).is_empty());
    assert_eq!(
        stats.requested_bricks, 0,
        "culling bound needed fix-ups: {stats:?}"
    );
    // Far ends belong to their own daughters.
    let dir = |s: f32| Vec3::new(s * 35f32.to_radians().sin(), 0.0, -35f32.to_radians().cos());
    for (p, &b) in mesh.positions_mm.iter().zip(&mesh.branch_ids) {
        if p.distance(dir(1.0) * 12.0) < 2.5 {
            assert_eq!(b, 1, "{p}");
        }
        if p.distance(dir(-1.0) * 12.0) < 2.5 {
            assert_eq!(b, 2, "{p}");
        }
        if p.z > 8.0 {
            assert_eq!(b, 0, "{p}");
        }
    }
    assert_centerline_inside(&t, &params, &mesh);
}

#[test]
fn three_level_tree_is_valid_and_keeps_its_centerlines_inside() {
    let t = three_level();
    let params = MeshParams::default();
    let (mesh, stats) = build_with_stats(&t, &params).expect("mesh");
    let r = assert_valid(&mesh, "three-level");
    assert_eq!(r.genus(), Some(0), "{r:?}");
    assert!(self_intersections(&mesh, 10).is_empty());
    assert_eq!(
        stats.requested_bricks, 0,
        "culling bound needed fix-ups: {stats:?}"
    );
    assert_centerline_inside(&t, &params, &mesh);
    // Every branch owns part of the surface.
    for b in 0..t.branches.len() as u32 {
        assert!(mesh.branch_ids.contains(&b), "branch {b} has no vertices");
    }
}

#[test]
fn trachea_has_c_shaped_rings_and_a_flat_posterior_wall() {
    let t = three_level();
    let params = smooth_params();
    let field = LumenField::new(&t, &params).expect("field");
    // Along the trachea (8 → 7.7 mm, 50 mm long, heading −z from z = 50), the wall radius in a
    // direction, found by bisection on the field.
    let wall = |along: f32, dir: Vec3| {
        let c = Vec3::new(0.0, 0.0, 50.0 - along);
        let (mut lo, mut hi) = (0.0f32, 12.0f32);
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            if field.value_mm(c + dir * mid) < 0.0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        lo
    };
    let spacing = params.cartilage_ring_spacing_mm;
    let depth = params.cartilage_ring_depth_mm;
    let (anterior, posterior, lateral) = (Vec3::NEG_Y, Vec3::Y, Vec3::X);
    // The trachea's radius at an arc length (points every 10 mm).
    let radii = &t.branches[0].radii_mm;
    let radius = |s: f32| {
        let i = ((s / 10.0) as usize).min(radii.len() - 2);
        let f = s / 10.0 - i as f32;
        radii[i] + (radii[i + 1] - radii[i]) * f
    };
    // Ring k is centred at (k + 0.5) × spacing; k = 2 is a ring, 3 × spacing lies between rings.
    let ring = 2.5 * spacing;
    let gap = 3.0 * spacing;
    let a_ring = wall(ring, anterior);
    let a_gap = wall(gap, anterior);
    assert!(
        (a_gap - radius(gap)).abs() < 0.01,
        "anterior wall {a_gap} vs {}",
        radius(gap)
    );
    assert!(
        (a_ring - (radius(ring) - depth)).abs() < 0.01,
        "anterior ridge at {a_ring}, expected {}",
        radius(ring) - depth
    );
    assert!(
        (wall(ring, lateral) - a_ring).abs() < 0.01,
        "rings cover the sides"
    );
    // The membranous wall: no ridge, and flat at (1 − flattening) × r.
    let p_ring = wall(ring, posterior);
    let p_gap = wall(gap, posterior);
    let flat = (1.0 - params.membranous_flattening) * radius(gap);
    assert!(
        (p_gap - flat).abs() < 0.01,
        "posterior wall at {p_gap}, flat at {flat}"
    );
    let flat_ring = (1.0 - params.membranous_flattening) * radius(ring);
    assert!(
        (p_ring - flat_ring).abs() < 0.01,
        "posterior ridge: {p_ring} vs {flat_ring}"
    );
    // Flat means a chord: wall points across the posterior side share one y.
    let y_at = |x: f32| {
        let d = Vec3::new(x, flat, 0.0).normalize();
        wall(gap, d) * d.y
    };
    assert!(
        (y_at(3.0) - y_at(0.0)).abs() < 0.01,
        "{} vs {}",
        y_at(3.0),
        y_at(0.0)
    );
    // No ring within one radius of the top: the first ridge is ring k = 1 at 1.5 × spacing.
    assert!((wall(0.5 * spacing + 2.0, anterior) - radius(5.0)).abs() < 0.01);
    assert!((wall(1.5 * spacing, anterior) - (radius(9.0) - depth)).abs() < 0.01);
}

#[test]
fn same_input_same_mesh_at_any_thread_count() {
    let t = y_bifurcation();
    let params = MeshParams::default();
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool")
            .install(|| build(&t, &params).expect("mesh"))
    };
    let one = run(1);
    let two = run(2);
    let bits = |m: &TriMesh| -> Vec<u32> {
        m.positions_mm
            .iter()
            .chain(&m.normals)
            .flat_map(|v| v.to_array())
            .chain(m.surface_coords.iter().flatten().copied())
            .map(f32::to_bits)
            .collect()
    };
    assert_eq!(one.triangles, two.triangles);
    assert_eq!(one.branch_ids, two.branch_ids);
    assert_eq!(bits(&one), bits(&two));
    assert_eq!(bits(&one), bits(&build(&t, &params).expect("mesh")));
}

#[test]
fn undulation_follows_the_tree_seed() {
    let mut t = straight_tube();
    let params = MeshParams {
        voxel_mm: 0.5,
        ..MeshParams::default()
    };
    let a = build(&t, &params).expect("mesh");
    t.seed = 8;
    let b = build(&t, &params).expect("mesh");
    assert_ne!(
        a.positions_mm, b.positions_mm,
        "the seed must move the mucosa"
    );
    assert_valid(&b, "seed 8");
    // The undulation is low: every vertex within amplitude + interpolation error of the radius.
    for p in &b.positions_mm {
        if p.z.abs() < 9.0 {
            let d = Vec3::new(p.x, p.y, 0.0).length() - 2.0;
            assert!(d.abs() <= params.mucosa_amplitude_mm + 0.05, "{d} at {p}");
        }
    }
    let smooth = MeshParams {
        mucosa_amplitude_mm: 0.0,
        ..params.clone()
    };
    let c = build(&t, &smooth).expect("mesh");
    t.seed = 9;
    assert_eq!(
        c,
        build(&t, &smooth).expect("mesh"),
        "no undulation: the seed is unused"
    );
}

#[test]
fn bad_input_gives_errors_not_panics() {
    let bad = MeshParams {
        voxel_mm: -1.0,
        ..MeshParams::default()
    };
    let err = build(&straight_tube(), &bad).expect_err("negative voxel");
    assert!(err.to_string().contains("`voxel_mm`"), "{err}");

    let mut t = straight_tube();
    t.branches.clear();
    assert!(matches!(
        build(&t, &MeshParams::default()),
        Err(MeshError::EmptyTree)
    ));

    type Spoil = fn(&mut Branch);
    let spoilers: [(&str, Spoil); 5] = [
        ("radii", |b| {
            b.radii_mm.pop();
        }),
        ("no centerline points", |b| {
            b.points_mm.clear();
            b.radii_mm.clear();
        }),
        ("outside", |b| b.points_mm[1].x = f32::NAN),
        ("radius", |b| b.radii_mm[2] = 0.0),
        ("child", |b| b.children.push(5)),
    ];
    for (what, spoil) in spoilers {
        let mut t = straight_tube();
        spoil(&mut t.branches[0]);
        let err = build(&t, &MeshParams::default()).expect_err(what);
        let msg = err.to_string();
        assert!(
            msg.contains("branch 0") && msg.contains(what),
            "{what}: {msg}"
        );
    }
}

#[test]
fn single_point_branch_is_a_sphere() {
    let t = tree(vec![branch(
        0,
        None,
        None,
        vec![],
        4,
        vec![Vec3::new(1.0, 2.0, 3.0)],
        vec![1.5],
    )]);
    let mesh = build(&t, &smooth_params()).expect("mesh");
    let r = assert_valid(&mesh, "sphere");
    assert_eq!(r.genus(), Some(0));
    for p in &mesh.positions_mm {
        let d = p.distance(Vec3::new(1.0, 2.0, 3.0)) - 1.5;
        assert!(d.abs() < 0.1 * smooth_params().voxel_mm, "{d}");
    }
}

/// Ten grown adult trees mesh to closed, outward-wound 2-manifolds with one component.
/// Debug builds are slow at the default 0.375 mm voxel, so the ten seeds use 0.75 mm; the
/// default resolution is checked on one seed below.
#[test]
fn grown_adult_trees_are_closed_outward_manifolds() {
    let params = MeshParams {
        voxel_mm: 0.75,
        ..MeshParams::default()
    };
    for seed in 0..10 {
        let tree = crate::anatomy::grow(&TreeParams::adult(), seed).expect("grows");
        let (mesh, stats) = build_with_stats(&tree, &params).expect("meshes");
        let r = assert_valid(&mesh, &format!("seed {seed}"));
        assert_eq!(r.components, 1, "seed {seed}: {r:?}");
        assert_eq!(stats.requested_bricks, 0, "seed {seed}: {stats:?}");
        if seed == 0 {
            // Hundreds of bricks and simplification regions: the thread count must not matter.
            let single = rayon::ThreadPoolBuilder::new()
                .num_threads(1)
                .build()
                .expect("pool")
                .install(|| build(&tree, &params).expect("meshes"));
            assert!(
                single == mesh,
                "seed 0: one thread and the default pool differ"
            );
        }
    }
}

/// The default resolution on a grown adult tree: valid, genus 0 (the grower keeps a wall
/// between lumens), free of self-intersections, every branch represented, and every centerline
/// point 0.6 × its radius inside the wall (checked with the field along 26 directions).
#[test]
fn grown_adult_tree_at_default_resolution() {
    let params = MeshParams::default();
    let tree = crate::anatomy::grow(&TreeParams::adult(), 7).expect("grows");
    let (mesh, stats) = build_with_stats(&tree, &params).expect("meshes");
    let r = assert_valid(&mesh, "adult seed 7");
    assert_eq!(r.genus(), Some(0), "{r:?}");
    assert_eq!(stats.requested_bricks, 0, "{stats:?}");
    let hits = self_intersections(&mesh, 10);
    assert!(hits.is_empty(), "self-intersections: {hits:?}");
    // Simplification keeps the count near a few triangles per square millimetre of wall.
    assert!(
        mesh.triangle_count() * 4 < stats.extracted_triangles,
        "{stats:?}"
    );
    let field = LumenField::new(&tree, &params).expect("field");
    let mut dirs = Vec::new();
    for x in -1..=1 {
        for y in -1..=1 {
            for z in -1..=1 {
                if (x, y, z) != (0, 0, 0) {
                    dirs.push(Vec3::new(x as f32, y as f32, z as f32).normalize());
                }
            }
        }
    }
    for b in &tree.branches {
        assert!(
            mesh.branch_ids.contains(&b.id),
            "branch {} has no vertices",
            b.id
        );
        for (&c, &r) in b.points_mm.iter().zip(&b.radii_mm) {
            for d in &dirs {
                for k in 0..=8 {
                    let q = c + *d * (0.6 * r * k as f32 / 8.0);
                    let v = field.value_mm(q);
                    assert!(v < 0.0, "branch {} point {c}: field {v} at {q}", b.id);
                }
            }
        }
    }
}
