//! Tests of the `Airway` as a whole: construction checks, branch lookup, landmarks, and the
//! folder round trip with its failure modes. Per-format and per-query tests sit in their files.

use glam::Vec3;
use rand::Rng;

use super::fixtures::{capped_tube, random_tree, small_tree, tube_mesh};
use super::*;
use crate::seed::stream;

fn small_airway() -> Airway {
    let tree = small_tree();
    let mesh = tube_mesh(&tree);
    Airway::new(tree, mesh).expect("fixture is valid")
}

/// A way of breaking a valid tree, for the construction-check tables.
type TreeEdit = Box<dyn Fn(&mut AirwayTree)>;
/// A way of breaking a valid mesh.
type MeshEdit = Box<dyn Fn(&mut TriMesh)>;

/// The field named by an `Invalid` error from `Airway::new`.
fn invalid_field(tree: AirwayTree, mesh: TriMesh) -> String {
    match Airway::new(tree, mesh) {
        Err(AirwayError::Invalid { field, .. }) => field,
        Err(other) => panic!("expected Invalid, got {other}"),
        Ok(_) => panic!("expected an error"),
    }
}

#[test]
fn new_rejects_broken_trees_naming_the_field() {
    let cases: Vec<(&str, TreeEdit)> = vec![
        ("tree.branches", Box::new(|t| t.branches.clear())),
        ("tree.branches[2].id", Box::new(|t| t.branches[2].id = 7)),
        // The parent's children list is checked first, so the mismatch is reported there.
        (
            "tree.branches[0].children[0]",
            Box::new(|t| t.branches[1].parent = None),
        ),
        (
            "tree.branches[3].parent",
            Box::new(|t| {
                t.branches[3].parent = Some(1);
                t.branches[2].children.retain(|&c| c != 3);
            }),
        ),
        (
            "tree.branches[0].children[1]",
            Box::new(|t| t.branches[0].children[1] = 3),
        ),
        (
            "tree.branches[0].children[1]",
            Box::new(|t| t.branches[0].children[1] = 99),
        ),
        (
            "tree.branches[2].generation",
            Box::new(|t| t.branches[2].generation = 4),
        ),
        (
            "tree.branches[0].horsfield_order",
            Box::new(|t| t.branches[0].horsfield_order = 1),
        ),
        (
            "tree.branches[3].points_mm",
            Box::new(|t| t.branches[3].points_mm.truncate(1)),
        ),
        (
            "tree.branches[3].radii_mm",
            Box::new(|t| t.branches[3].radii_mm.push(1.0)),
        ),
        (
            "tree.branches[1].points_mm[2]",
            Box::new(|t| t.branches[1].points_mm[2].y = f32::NAN),
        ),
        (
            "tree.branches[4].radii_mm[1]",
            Box::new(|t| t.branches[4].radii_mm[1] = -1.0),
        ),
        (
            "tree.branches[4].radii_mm[0]",
            Box::new(|t| t.branches[4].radii_mm[0] = f32::INFINITY),
        ),
    ];
    for (expected, break_it) in cases {
        let mut tree = small_tree();
        break_it(&mut tree);
        assert_eq!(invalid_field(tree, TriMesh::default()), expected);
    }
}

#[test]
fn new_rejects_broken_meshes_naming_the_field() {
    let cases: Vec<(&str, MeshEdit)> = vec![
        (
            "mesh.normals",
            Box::new(|m| {
                m.normals.pop();
            }),
        ),
        (
            "mesh.branch_ids",
            Box::new(|m| {
                m.branch_ids.pop();
            }),
        ),
        (
            "mesh.surface_coords",
            Box::new(|m| {
                m.surface_coords.pop();
            }),
        ),
        (
            "mesh.positions_mm[5]",
            Box::new(|m| m.positions_mm[5].x = f32::NAN),
        ),
        ("mesh.normals[3]", Box::new(|m| m.normals[3] *= 1.01)),
        ("mesh.normals[4]", Box::new(|m| m.normals[4] = Vec3::ZERO)),
        ("mesh.branch_ids[6]", Box::new(|m| m.branch_ids[6] = 5)),
        (
            "mesh.surface_coords[2][1]",
            Box::new(|m| m.surface_coords[2][1] = f32::NAN),
        ),
        (
            "mesh.triangles[7]",
            Box::new(|m| m.triangles[7][2] = 1_000_000),
        ),
    ];
    for (expected, break_it) in cases {
        let tree = small_tree();
        let mut mesh = tube_mesh(&tree);
        break_it(&mut mesh);
        assert_eq!(invalid_field(tree, mesh), expected);
    }
}

#[test]
fn landmarks_are_the_named_branches_in_id_order() {
    let airway = small_airway();
    let names: Vec<(BranchId, &str)> = airway
        .landmarks()
        .iter()
        .map(|l| (l.branch, l.name.as_str()))
        .collect();
    assert_eq!(names, [(0, "Trachea"), (1, "RMB"), (2, "LMB"), (3, "LUL")]);
    for l in airway.landmarks() {
        assert_eq!(
            l.points_mm,
            airway.tree().branches[l.branch as usize].points_mm
        );
    }
}

#[test]
fn branch_at_finds_the_branch_around_points_inside_each_lumen() {
    let airway = small_airway();
    let mut rng = stream(1, "test.airway.branch_at", 0);
    for b in &airway.tree().branches {
        for (w, r) in b.points_mm.windows(2).zip(b.radii_mm.windows(2)) {
            let axis = (w[1] - w[0]).normalize();
            let side = axis.any_orthonormal_vector();
            // Away from the segment ends, where neighbouring branches' lumens overlap.
            for _ in 0..20 {
                let f: f32 = rng.random_range(0.35..0.65);
                let angle: f32 = rng.random_range(0.0..std::f32::consts::TAU);
                let offset = glam::Quat::from_axis_angle(axis, angle) * side;
                let radius = r[0] + (r[1] - r[0]) * f;
                let depth: f32 = rng.random_range(0.0..0.5);
                let p = w[0] + (w[1] - w[0]) * f + offset * radius * depth;
                assert_eq!(airway.branch_at(p), Some(b.id), "branch {} point {p}", b.id);
            }
        }
    }
    // Far outside every lumen.
    assert_eq!(airway.branch_at(Vec3::new(0.0, 60.0, 50.0)), None);
    assert_eq!(airway.branch_at(Vec3::splat(f32::NAN)), None);
    assert_eq!(airway.branch_at_with_tolerance(Vec3::ZERO, -0.5), None);
}

#[test]
fn branch_at_prefers_the_lumen_the_point_is_in_over_the_nearest_centerline() {
    // A wide parent beside a thin daughter: a point 8 mm from the parent axis (inside its 10 mm
    // lumen) but 5 mm from the thin daughter's axis (outside its 1 mm lumen) is in the parent,
    // although the daughter's centerline is nearer.
    use super::fixtures::branch;
    let tree = AirwayTree {
        seed: 0,
        params: crate::anatomy::TreeParams::adult(),
        branches: vec![
            branch(
                0,
                None,
                None,
                vec![1],
                0,
                2,
                None,
                vec![Vec3::new(0.0, 0.0, 50.0), Vec3::ZERO],
                vec![10.0, 10.0],
            ),
            branch(
                1,
                None,
                Some(0),
                vec![],
                1,
                1,
                None,
                vec![Vec3::ZERO, Vec3::new(13.0, 0.0, 30.0)],
                vec![1.0, 1.0],
            ),
        ],
    };
    let airway = Airway::new(tree, TriMesh::default()).expect("valid");
    let p = Vec3::new(8.0, 0.0, 25.0);
    let nearest = airway.nearest_centerline(p).expect("finite");
    assert_eq!(
        nearest.branch, 1,
        "the daughter's centerline is the nearer one"
    );
    assert_eq!(airway.branch_at(p), Some(0));
}

#[test]
fn distance_to_centerline_matches_the_nearest_hit() {
    let airway = Airway::new(random_tree(3, 40), TriMesh::default()).expect("valid");
    let mut rng = stream(3, "test.airway.distance", 0);
    for _ in 0..200 {
        let p = Vec3::new(
            rng.random_range(-80.0..80.0),
            rng.random_range(-80.0..80.0),
            rng.random_range(-150.0..120.0),
        );
        let hit = airway.nearest_centerline(p).expect("finite");
        assert_eq!(airway.distance_to_centerline_mm(p), Some(hit.distance_mm));
    }
    assert_eq!(
        airway.distance_to_centerline_mm(Vec3::new(f32::INFINITY, 0.0, 0.0)),
        None
    );
}

#[test]
fn save_load_round_trip_is_exact() {
    let dir = tempfile::tempdir().expect("temp dir");
    // A centerline-only airway is valid in memory but not as a folder.
    let no_mesh = Airway::new(random_tree(9, 60), TriMesh::default()).expect("valid");
    let err = no_mesh.save(dir.path()).expect_err("no triangles");
    assert!(err.to_string().contains("at least one triangle"), "{err}");
    assert!(!dir.path().join("airway.json").exists());
    {
        let airway = small_airway();
        airway.save(dir.path()).expect("save");
        let back = Airway::load(dir.path()).expect("load");
        assert_eq!(back.tree(), airway.tree());
        let (a, b) = (airway.mesh(), back.mesh());
        let bits = |v: &[Vec3]| -> Vec<[u32; 3]> {
            v.iter()
                .map(|p| [p.x.to_bits(), p.y.to_bits(), p.z.to_bits()])
                .collect()
        };
        assert_eq!(bits(&a.positions_mm), bits(&b.positions_mm));
        assert_eq!(bits(&a.normals), bits(&b.normals));
        assert_eq!(a.branch_ids, b.branch_ids);
        let coord_bits = |m: &TriMesh| -> Vec<[u32; 2]> {
            m.surface_coords
                .iter()
                .map(|c| c.map(f32::to_bits))
                .collect()
        };
        assert_eq!(coord_bits(a), coord_bits(b));
        assert_eq!(a.triangles, b.triangles);
        // No temporary files are left behind.
        let mut names: Vec<String> = std::fs::read_dir(dir.path())
            .expect("list")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        assert_eq!(names, ["airway.glb", "airway.json", "airway.ply"]);
    }
}

#[test]
fn the_same_airway_gives_byte_identical_files() {
    let (d1, d2) = (
        tempfile::tempdir().expect("dir"),
        tempfile::tempdir().expect("dir"),
    );
    small_airway().save(d1.path()).expect("save");
    small_airway().save(d2.path()).expect("save");
    for name in [json::FILE_NAME, ply::FILE_NAME, glb::FILE_NAME] {
        let a = std::fs::read(d1.path().join(name)).expect("read");
        let b = std::fs::read(d2.path().join(name)).expect("read");
        assert!(!a.is_empty());
        assert!(
            a == b,
            "{name} differs between two saves of the same airway"
        );
    }
}

#[test]
fn save_into_a_file_path_fails_naming_it() {
    let dir = tempfile::tempdir().expect("temp dir");
    let file = dir.path().join("not-a-folder");
    std::fs::write(&file, b"x").expect("write");
    let err = small_airway()
        .save(&file)
        .expect_err("a file is not a folder");
    assert!(
        matches!(&err, AirwayError::Io { action: "create the folder for", path, .. } if *path == file),
        "{err}"
    );
    assert!(
        err.to_string().ends_with(&file.display().to_string()),
        "{err}"
    );
}

#[test]
fn load_refuses_a_file_for_the_folder_and_a_ply_without_faces() {
    let dir = tempfile::tempdir().expect("temp dir");
    small_airway().save(dir.path()).expect("save");
    let file = dir.path().join("airway.json");
    let err = Airway::load(&file).expect_err("a file");
    assert!(matches!(&err, AirwayError::NotAFolder { .. }), "{err}");
    let msg = err.to_string();
    assert!(
        msg.contains("must be an airway folder") && msg.ends_with(&file.display().to_string()),
        "{msg}"
    );
    // The same vertices with `element face 0`.
    let mut mesh = small_airway().mesh().clone();
    mesh.triangles.clear();
    let ply = dir.path().join(ply::FILE_NAME);
    std::fs::write(&ply, ply::encode(&mesh)).expect("write");
    let err = Airway::load(dir.path()).expect_err("no faces");
    let msg = err.to_string();
    assert!(
        matches!(&err, AirwayError::Ply { .. })
            && msg.contains("element face 0")
            && msg.ends_with(&ply.display().to_string()),
        "{msg}"
    );
}

#[test]
fn load_reports_missing_and_corrupt_files_naming_them() {
    let dir = tempfile::tempdir().expect("temp dir");
    let err = Airway::load(dir.path()).expect_err("empty folder");
    assert!(
        matches!(&err, AirwayError::Missing { path } if path.ends_with("airway.json")),
        "{err}"
    );
    assert!(
        err.to_string()
            .ends_with(&dir.path().join("airway.json").display().to_string())
    );

    small_airway().save(dir.path()).expect("save");
    std::fs::remove_file(dir.path().join("airway.ply")).expect("remove");
    let err = Airway::load(dir.path()).expect_err("no ply");
    assert!(
        matches!(&err, AirwayError::Missing { path } if path.ends_with("airway.ply")),
        "{err}"
    );

    // A mesh whose branch ids name branches the tree does not have.
    let tree = small_tree();
    let mesh = capped_tube(Vec3::ZERO, Vec3::Z, 1.0, 8, 1, 4);
    Airway::new(tree.clone(), mesh)
        .expect("valid")
        .save(dir.path())
        .expect("save");
    let mut fewer = tree;
    fewer.branches.truncate(1);
    fewer.branches[0].children.clear();
    fewer.branches[0].horsfield_order = 1;
    std::fs::write(dir.path().join("airway.json"), json::encode(&fewer)).expect("write");
    let err = Airway::load(dir.path()).expect_err("branch ids out of range");
    match &err {
        AirwayError::InvalidField { field, path, .. } => {
            assert_eq!(field, "branch_ids[0]");
            assert!(path.ends_with("airway.ply"));
        }
        other => panic!("expected InvalidField, got {other}"),
    }
}

#[test]
fn truncated_and_garbled_folders_give_errors_not_panics() {
    let dir = tempfile::tempdir().expect("temp dir");
    let airway = small_airway();
    airway.save(dir.path()).expect("save");
    let json_bytes = std::fs::read(dir.path().join("airway.json")).expect("read");
    let ply_bytes = std::fs::read(dir.path().join("airway.ply")).expect("read");
    let mut rng = stream(5, "test.airway.garble", 0);
    for (name, good) in [("airway.json", &json_bytes), ("airway.ply", &ply_bytes)] {
        // Every truncation of the header region and a sample of the body.
        // (Cutting only trailing whitespace off the JSON leaves it valid, so cuts stop before.)
        let end = good.trim_ascii_end().len();
        let mut cuts: Vec<usize> = (0..end.min(1200)).collect();
        cuts.extend((0..200).map(|_| rng.random_range(0..end)));
        for cut in cuts {
            std::fs::write(dir.path().join(name), &good[..cut]).expect("write");
            assert!(
                Airway::load(dir.path()).is_err(),
                "{name} cut at {cut} loaded"
            );
        }
        // Random byte flips: may load (a flipped mantissa bit is still a valid file) but must
        // never panic.
        for _ in 0..300 {
            let mut bad = good.clone();
            for _ in 0..rng.random_range(1..4) {
                let i = rng.random_range(0..bad.len());
                bad[i] ^= 1 << rng.random_range(0..8);
            }
            std::fs::write(dir.path().join(name), &bad).expect("write");
            let _ = Airway::load(dir.path());
        }
        std::fs::write(dir.path().join(name), good).expect("restore");
    }
    Airway::load(dir.path()).expect("restored folder loads");
}

/// One straight branch of radius `tree_radius_mm` inside a closed tube of radius 9 mm (64
/// sides) from z = 100 down to z = 0.
fn tube_airway(tree_radius_mm: f32) -> Airway {
    use super::fixtures::branch;
    let (top, bottom) = (Vec3::new(0.0, 0.0, 100.0), Vec3::ZERO);
    let tree = AirwayTree {
        seed: 0,
        params: crate::anatomy::TreeParams::adult(),
        branches: vec![branch(
            0,
            Some("Trachea"),
            None,
            vec![],
            0,
            1,
            None,
            vec![top, bottom],
            vec![tree_radius_mm; 2],
        )],
    };
    Airway::new(tree, capped_tube(top, bottom, 9.0, 64, 10, 0)).expect("valid")
}

#[test]
fn wall_queries_on_a_closed_tube() {
    let airway = tube_airway(9.0);
    assert!(airway.wall_bvh().is_some());
    // The 64-gon's inradius: the nearest wall is a flat facet at most this far out.
    let inradius = 9.0 * (std::f32::consts::PI / 64.0).cos();
    for (p, inside) in [
        (Vec3::new(0.0, 0.0, 50.0), true),
        (Vec3::new(5.0, 3.0, 20.0), true),
        (Vec3::new(0.0, -8.5, 99.0), true),
        (Vec3::new(9.5, 0.0, 50.0), false),
        (Vec3::new(0.0, 0.0, 101.0), false),
        (Vec3::new(0.0, 0.0, -0.5), false),
        (Vec3::new(40.0, 40.0, 40.0), false),
    ] {
        assert_eq!(airway.inside(p), inside, "{p}");
        let d = airway.distance_to_wall_mm(p).expect("mesh present");
        let radial = p.truncate().length();
        let expected = if p.z > 100.0 || p.z < 0.0 {
            // Beyond a cap, straight above or below its centre.
            if p.z > 100.0 { p.z - 100.0 } else { -p.z }
        } else if inside {
            (9.0 - radial).min(100.0 - p.z).min(p.z)
        } else {
            radial - 9.0
        };
        assert!(
            (d - expected).abs() <= 9.0 - inradius + 1e-4,
            "{p}: wall {d}, expected about {expected}"
        );
        let signed = airway.signed_distance_to_wall_mm(p).expect("mesh present");
        assert_eq!(signed, if inside { d } else { -d });
        let wall = airway.nearest_wall(p).expect("mesh present");
        assert!((wall.point_mm.distance(p) - d).abs() < 1e-4);
    }
    assert!(!airway.inside(Vec3::NAN));
    assert_eq!(airway.distance_to_wall_mm(Vec3::NAN), None);
}

#[test]
fn wall_queries_answer_nothing_without_a_mesh() {
    let airway = Airway::new(small_tree(), TriMesh::default()).expect("valid");
    assert!(airway.wall_bvh().is_none());
    assert!(!airway.inside(Vec3::new(0.0, 0.0, 50.0)));
    assert_eq!(airway.distance_to_wall_mm(Vec3::ZERO), None);
    assert_eq!(airway.signed_distance_to_wall_mm(Vec3::ZERO), None);
    assert_eq!(airway.nearest_wall(Vec3::ZERO), None);
}

#[test]
fn branch_at_falls_back_to_the_nearest_centerline_inside_the_mesh() {
    // The centerline says 4 mm but the wall is at 9 mm: 7 mm off the axis is beyond
    // 4 × (1 + tolerance) yet inside the mesh, so it belongs to the (only) branch; 12 mm off the
    // axis is outside everything.
    let airway = tube_airway(4.0);
    assert_eq!(airway.branch_at(Vec3::new(7.0, 0.0, 50.0)), Some(0));
    assert_eq!(airway.branch_at(Vec3::new(0.0, 2.0, 50.0)), Some(0));
    assert_eq!(airway.branch_at(Vec3::new(12.0, 0.0, 50.0)), None);
    assert_eq!(airway.branch_at(Vec3::new(0.0, 0.0, 130.0)), None);
}

/// Tests on a grown adult tree and its mesh (see `fixtures::grown_airway`).
mod grown {
    use super::*;
    use crate::airway::fixtures::{GROWN_VOXEL_MM as VOXEL_MM, grown_airway as airway};

    #[test]
    fn grown_airway_round_trips_exactly_and_byte_identically() {
        let airway = airway();
        let (d1, d2) = (
            tempfile::tempdir().expect("dir"),
            tempfile::tempdir().expect("dir"),
        );
        airway.save(d1.path()).expect("save");
        airway.save(d2.path()).expect("save again");
        for name in [json::FILE_NAME, ply::FILE_NAME, glb::FILE_NAME] {
            let a = std::fs::read(d1.path().join(name)).expect("read");
            let b = std::fs::read(d2.path().join(name)).expect("read");
            assert!(a == b, "{name} differs between two saves");
        }
        let back = Airway::load(d1.path()).expect("load");
        assert_eq!(back.tree(), airway.tree());
        // Bit-equal floats compare equal with `==` (no NaNs: they are rejected on construction).
        assert_eq!(back.mesh(), airway.mesh());
        let (a, b) = (airway.mesh(), back.mesh());
        assert!(
            a.positions_mm
                .iter()
                .zip(&b.positions_mm)
                .all(|(p, q)| p.to_array().map(f32::to_bits) == q.to_array().map(f32::to_bits))
        );
        assert!(
            a.normals
                .iter()
                .zip(&b.normals)
                .all(|(p, q)| p.to_array().map(f32::to_bits) == q.to_array().map(f32::to_bits))
        );
    }

    #[test]
    fn nearest_centerline_equals_brute_force_on_the_grown_tree() {
        let airway = airway();
        let (lo, hi) = airway.mesh().bounds_mm().expect("mesh has vertices");
        let mut rng = stream(7, "test.airway.grown.points", 0);
        for _ in 0..3000 {
            let p = lo + (hi - lo) * Vec3::new(rng.random(), rng.random(), rng.random());
            assert_eq!(
                airway.nearest_centerline(p),
                airway.centerlines.brute_force(p, None),
                "{p}"
            );
            assert_eq!(
                airway
                    .centerlines
                    .nearest_within_lumen(p, 1.0 + BRANCH_TOLERANCE),
                airway
                    .centerlines
                    .brute_force(p, Some(1.0 + BRANCH_TOLERANCE)),
                "{p}"
            );
        }
    }

    #[test]
    fn branch_at_and_inside_agree_with_every_grown_branch() {
        let airway = airway();
        for b in &airway.tree().branches {
            // The middle of the middle segment, and half a radius off it, away from the joints.
            let k = (b.points_mm.len() - 2) / 2;
            let (a, c) = (b.points_mm[k], b.points_mm[k + 1]);
            let mid = a.lerp(c, 0.5);
            let r = 0.5 * (b.radii_mm[k] + b.radii_mm[k + 1]);
            let side = (c - a).normalize_or_zero().any_orthonormal_vector();
            // On the centerline the lumen-gated search answers without the mesh.
            assert_eq!(
                airway.branch_at(mid),
                Some(b.id),
                "branch {} ({:?}) at {mid}",
                b.id,
                b.name
            );
            // Mesh-dependent checks only where the lumen spans several voxels: at 1 mm voxels a
            // sub-millimetre radius is not resolved, which is the mesh's business, not ours.
            let mut points = Vec::new();
            if r >= 2.0 * VOXEL_MM {
                points.push(mid);
            }
            if r >= 3.0 * VOXEL_MM {
                points.extend([mid + side * (0.5 * r), mid - side * (0.5 * r)]);
            }
            for p in points {
                assert_eq!(
                    airway.branch_at(p),
                    Some(b.id),
                    "branch {} ({:?}) at {p}",
                    b.id,
                    b.name
                );
                assert!(
                    airway.inside(p),
                    "branch {} (r {r} mm) point {p} is outside the mesh",
                    b.id
                );
                let wall = airway.signed_distance_to_wall_mm(p).expect("mesh");
                assert!(
                    wall > 0.0,
                    "branch {} point {p}: signed wall distance {wall}",
                    b.id
                );
            }
        }
        let (lo, _) = airway.mesh().bounds_mm().expect("mesh has vertices");
        let outside = lo - Vec3::splat(10.0);
        assert!(!airway.inside(outside));
        assert_eq!(airway.branch_at(outside), None);
    }

    #[test]
    fn landmarks_are_the_grown_named_branches() {
        let airway = airway();
        let named: Vec<BranchId> = airway.tree().named_branches().map(|b| b.id).collect();
        let ids: Vec<BranchId> = airway.landmarks().iter().map(|l| l.branch).collect();
        assert_eq!(ids, named);
        for name in ["Trachea", "RMB", "LMB", "RB1", "RB10", "LB6", "LB10"] {
            assert!(
                airway.landmarks().iter().any(|l| l.name == name),
                "no landmark {name}"
            );
        }
    }
}

#[test]
fn a_scene_of_the_airway_reuses_its_bvh_and_equals_a_fresh_one() {
    use crate::render::{Appearance, MucosaTexture, Scene};
    let airway = small_airway();
    let shared = Scene::of_airway(&airway, Appearance::default(), MucosaTexture::flat())
        .expect("a valid airway makes a valid scene");
    let fresh = Scene::new(
        airway.mesh().clone(),
        Appearance::default(),
        MucosaTexture::flat(),
    )
    .expect("valid");
    assert_eq!(Some(&shared.bvh), airway.wall_bvh());
    assert_eq!(shared.bvh, fresh.bvh);
    assert_eq!(shared.mesh, fresh.mesh);
    // Without a mesh there is nothing to reuse, and the scene refuses as `Scene::new` does.
    let empty = Airway::new(small_tree(), TriMesh::default()).expect("valid");
    assert!(Scene::of_airway(&empty, Appearance::default(), MucosaTexture::flat()).is_err());
}
