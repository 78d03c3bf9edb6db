//! Hand-built trees and meshes for the airway tests: small enough to reason about by hand,
//! independent of growth and meshing.

use std::f32::consts::TAU;

use glam::Vec3;
use rand::Rng;

use std::sync::OnceLock;

use super::Airway;
use crate::anatomy::{AirwayTree, Branch, BranchId, Lobe, TreeParams, grow};
use crate::mesh::{MeshParams, TriMesh, build};
use crate::seed::stream;

/// A branch from explicit points and radii.
#[expect(
    clippy::too_many_arguments,
    reason = "a test helper taking Branch's fields in their declared order"
)]
pub(crate) fn branch(
    id: BranchId,
    name: Option<&str>,
    parent: Option<BranchId>,
    children: Vec<BranchId>,
    generation: u32,
    horsfield_order: u32,
    lobe: Option<Lobe>,
    points_mm: Vec<Vec3>,
    radii_mm: Vec<f32>,
) -> Branch {
    Branch {
        id,
        name: name.map(str::to_owned),
        parent,
        children,
        generation,
        horsfield_order,
        lobe,
        points_mm,
        radii_mm,
    }
}

/// Five branches: trachea → RMB, LMB; LMB → LUL (named), and one unnamed lower branch.
/// The trachea is slightly curved (five points); daughters start at their parent's last point.
pub(crate) fn small_tree() -> AirwayTree {
    let carina = Vec3::ZERO;
    let lmb_end = Vec3::new(40.0, 5.0, -30.0);
    AirwayTree {
        seed: 42,
        params: TreeParams::adult(),
        branches: vec![
            branch(
                0,
                Some("Trachea"),
                None,
                vec![1, 2],
                0,
                3,
                None,
                vec![
                    Vec3::new(0.0, 0.0, 110.0),
                    Vec3::new(1.0, 0.5, 80.0),
                    Vec3::new(1.5, 1.0, 55.0),
                    Vec3::new(1.0, 0.5, 25.0),
                    carina,
                ],
                vec![9.0, 8.8, 8.6, 8.4, 8.2],
            ),
            branch(
                1,
                Some("RMB"),
                Some(0),
                vec![],
                1,
                1,
                None,
                vec![
                    carina,
                    Vec3::new(-12.0, 2.0, -10.0),
                    Vec3::new(-25.0, 4.0, -20.0),
                ],
                vec![7.0, 6.6, 6.2],
            ),
            branch(
                2,
                Some("LMB"),
                Some(0),
                vec![3, 4],
                1,
                2,
                None,
                vec![carina, Vec3::new(20.0, 3.0, -14.0), lmb_end],
                vec![6.0, 5.7, 5.4],
            ),
            branch(
                3,
                Some("LUL"),
                Some(2),
                vec![],
                2,
                1,
                Some(Lobe::LUL),
                vec![lmb_end, Vec3::new(52.0, 0.0, -10.0)],
                vec![4.5, 4.2],
            ),
            branch(
                4,
                None,
                Some(2),
                vec![],
                2,
                1,
                Some(Lobe::LLL),
                vec![lmb_end, Vec3::new(50.0, 12.0, -55.0)],
                vec![4.8, 4.4],
            ),
        ],
    }
}

/// A random tree of `count` branches for brute-force comparisons: each branch leaves from a
/// random earlier branch's end with a random 2–8-point polyline, some with repeated points
/// (zero-length segments). Structure fields are consistent so `Airway::new` accepts it.
pub(crate) fn random_tree(seed: u64, count: usize) -> AirwayTree {
    let mut rng = stream(seed, "test.airway.random_tree", 0);
    let mut branches: Vec<Branch> = Vec::with_capacity(count);
    for id in 0..count {
        let parent = (id > 0).then(|| rng.random_range(0..id));
        let start = parent.map_or(Vec3::new(0.0, 0.0, 100.0), |p| {
            *branches[p]
                .points_mm
                .last()
                .expect("every branch has points")
        });
        let n = rng.random_range(2..=8);
        let mut points = vec![start];
        let mut radii = vec![rng.random_range(0.5..8.0_f32)];
        for _ in 1..n {
            let last = *points.last().expect("non-empty");
            let step = if rng.random_bool(0.1) {
                Vec3::ZERO
            } else {
                Vec3::new(
                    rng.random_range(-15.0..15.0),
                    rng.random_range(-15.0..15.0),
                    rng.random_range(-20.0..5.0),
                )
            };
            points.push(last + step);
            radii.push(rng.random_range(0.5..8.0_f32));
        }
        let generation = parent.map_or(0, |p| branches[p].generation + 1);
        if let Some(p) = parent {
            branches[p].children.push(id as BranchId);
        }
        branches.push(branch(
            id as BranchId,
            (id % 3 == 0).then(|| format!("B{id}")).as_deref(),
            parent.map(|p| p as BranchId),
            vec![],
            generation,
            1,
            None,
            points,
            radii,
        ));
    }
    // Horsfield orders bottom-up: children always come after their parent.
    for i in (0..count).rev() {
        let order = branches[i]
            .children
            .iter()
            .map(|&c| branches[c as usize].horsfield_order)
            .max()
            .map_or(1, |m| m + 1);
        branches[i].horsfield_order = order;
    }
    AirwayTree {
        seed,
        params: TreeParams::adult(),
        branches,
    }
}

/// A closed, outward-wound tube of `radius_mm` around the segment `start`→`end`, with flat caps,
/// `sides` vertices around and `rings` rings along, every vertex labelled `branch`. Normals are
/// radial on the side and axial on the caps (cap rims are separate vertices so each face gets
/// its own normal).
pub(crate) fn capped_tube(
    start: Vec3,
    end: Vec3,
    radius_mm: f32,
    sides: u32,
    rings: u32,
    branch: u32,
) -> TriMesh {
    let axis = (end - start).normalize_or_zero();
    let helper = if axis.x.abs() < 0.9 { Vec3::X } else { Vec3::Y };
    let u = axis.cross(helper).normalize_or_zero();
    let v = axis.cross(u);
    let length = start.distance(end);
    let mut mesh = TriMesh::default();
    let push = |m: &mut TriMesh, p: Vec3, n: Vec3, along: f32, around: f32| {
        m.positions_mm.push(p);
        m.normals.push(n);
        m.branch_ids.push(branch);
        m.surface_coords.push([along, around]);
        (m.positions_mm.len() - 1) as u32
    };
    // Side rings.
    for r in 0..=rings {
        let f = r as f32 / rings as f32;
        for s in 0..sides {
            let a = TAU * s as f32 / sides as f32;
            let radial = u * a.cos() + v * a.sin();
            push(
                &mut mesh,
                start + axis * (length * f) + radial * radius_mm,
                radial,
                length * f,
                a,
            );
        }
    }
    for r in 0..rings {
        for s in 0..sides {
            let a = r * sides + s;
            let b = r * sides + (s + 1) % sides;
            let c = a + sides;
            let d = b + sides;
            // (u, v, axis) is right-handed, so going around from u towards v and then along the
            // axis winds counter-clockwise seen from outside.
            mesh.triangles.push([a, b, d]);
            mesh.triangles.push([a, d, c]);
        }
    }
    // Caps: a centre vertex and a rim with the cap's own normal.
    for (centre, normal, along, rim_ring) in [(start, -axis, 0.0, 0), (end, axis, length, rings)] {
        let c = push(&mut mesh, centre, normal, along, 0.0);
        let rim0 = mesh.positions_mm.len() as u32;
        for s in 0..sides {
            let p = mesh.positions_mm[(rim_ring * sides + s) as usize];
            let around = mesh.surface_coords[(rim_ring * sides + s) as usize][1];
            push(&mut mesh, p, normal, along, around);
        }
        for s in 0..sides {
            let a = rim0 + s;
            let b = rim0 + (s + 1) % sides;
            if rim_ring == 0 {
                mesh.triangles.push([c, b, a]);
            } else {
                mesh.triangles.push([c, a, b]);
            }
        }
    }
    mesh
}

/// The union of one capped tube per segment of every branch (overlapping, each closed): a mesh
/// with every per-vertex field filled, for file tests.
pub(crate) fn tube_mesh(tree: &AirwayTree) -> TriMesh {
    let mut mesh = TriMesh::default();
    for b in &tree.branches {
        for (w, r) in b.points_mm.windows(2).zip(&b.radii_mm) {
            let tube = capped_tube(w[0], w[1], *r, 12, 3, b.id);
            let offset = mesh.positions_mm.len() as u32;
            mesh.positions_mm.extend(tube.positions_mm);
            mesh.normals.extend(tube.normals);
            mesh.branch_ids.extend(tube.branch_ids);
            mesh.surface_coords.extend(tube.surface_coords);
            mesh.triangles
                .extend(tube.triangles.iter().map(|t| t.map(|i| i + offset)));
        }
    }
    mesh
}

/// Voxel size of [`grown_airway`]'s mesh: coarser than the default 0.375 mm so debug tests
/// build it in seconds; lumens below about two voxels across are not resolved at this size.
pub(crate) const GROWN_VOXEL_MM: f32 = 1.0;

/// `grow(adult, seed 7)` meshed at [`GROWN_VOXEL_MM`], built once per test binary.
pub(crate) fn grown_airway() -> &'static Airway {
    static AIRWAY: OnceLock<Airway> = OnceLock::new();
    AIRWAY.get_or_init(|| {
        let tree = grow(&TreeParams::adult(), 7).expect("the adult preset grows");
        let params = MeshParams {
            voxel_mm: GROWN_VOXEL_MM,
            ..MeshParams::default()
        };
        let mesh = build(&tree, &params).expect("the grown tree meshes");
        Airway::new(tree, mesh).expect("grown tree and mesh satisfy every airway invariant")
    })
}
