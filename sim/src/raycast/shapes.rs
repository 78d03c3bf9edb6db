//! Analytic meshes for tests and benchmarks: closed cylinders (exact polygonal prisms whose ray
//! hits have closed forms) and open tube networks with realistic triangle counts.
//!
//! They follow [`TriMesh`]'s conventions (outward winding and normals, `[along_mm, around_rad]`
//! surface coordinates) so renderers see them like meshes from `mesh::build`.

use std::f32::consts::TAU;

use glam::{Quat, Vec3};

use crate::mesh::TriMesh;

/// Appends a tube of `segments` facets around and `rings` slices along, from `start` along the
/// unit `axis` for `length_mm`, to `mesh`. The first vertex of each ring lies along `side` (a unit
/// vector perpendicular to `axis`); angles grow right-handed about `axis`. Returns the index of
/// the tube's first vertex. Branch id and surface coordinates are set per vertex.
#[expect(
    clippy::too_many_arguments,
    reason = "a plain geometric recipe; a struct adds nothing"
)]
fn push_tube(
    mesh: &mut TriMesh,
    start: Vec3,
    axis: Vec3,
    side: Vec3,
    radius_mm: f32,
    length_mm: f32,
    segments: u32,
    rings: u32,
    branch_id: u32,
) -> u32 {
    let base = mesh.positions_mm.len() as u32;
    let third = axis.cross(side);
    for j in 0..=rings {
        let along = length_mm * j as f32 / rings as f32;
        for i in 0..segments {
            let angle = TAU * i as f32 / segments as f32;
            let radial = side * angle.cos() + third * angle.sin();
            mesh.positions_mm
                .push(start + axis * along + radial * radius_mm);
            mesh.normals.push(radial);
            mesh.branch_ids.push(branch_id);
            mesh.surface_coords.push([along, angle]);
        }
    }
    for j in 0..rings {
        for i in 0..segments {
            let i1 = (i + 1) % segments;
            let a = base + j * segments + i;
            let b = base + j * segments + i1;
            let c = base + (j + 1) * segments + i;
            let d = base + (j + 1) * segments + i1;
            // Outward: (angle step) × (axis step) = radial.
            mesh.triangles.push([a, b, c]);
            mesh.triangles.push([b, d, c]);
        }
    }
    base
}

/// Appends a flat cap over ring `ring_first .. ring_first + segments` at `centre` with outward
/// normal `normal`; `flip` reverses the fan so its winding matches `normal`.
#[expect(
    clippy::too_many_arguments,
    reason = "a plain geometric recipe; a struct adds nothing"
)]
fn push_cap(
    mesh: &mut TriMesh,
    ring_first: u32,
    segments: u32,
    centre: Vec3,
    normal: Vec3,
    along_mm: f32,
    branch_id: u32,
    flip: bool,
) {
    // The rim is duplicated (same positions, so still watertight) to carry the cap's normal.
    let rim = mesh.positions_mm.len() as u32;
    for i in 0..segments {
        let v = (ring_first + i) as usize;
        mesh.positions_mm.push(mesh.positions_mm[v]);
        mesh.normals.push(normal);
        mesh.branch_ids.push(branch_id);
        mesh.surface_coords
            .push([along_mm, TAU * i as f32 / segments as f32]);
    }
    let c = mesh.positions_mm.len() as u32;
    mesh.positions_mm.push(centre);
    mesh.normals.push(normal);
    mesh.branch_ids.push(branch_id);
    mesh.surface_coords.push([along_mm, 0.0]);
    for i in 0..segments {
        let a = rim + i;
        let b = rim + (i + 1) % segments;
        mesh.triangles
            .push(if flip { [c, b, a] } else { [c, a, b] });
    }
}

/// A closed cylinder (a regular `segments`-gon prism with flat caps) of circumradius `radius_mm`
/// around the z axis from z = 0 to z = `length_mm`; vertex `i` of each ring is at angle
/// `2π·i/segments` from +x. Watertight; every vertex has branch `branch_id`.
pub fn closed_cylinder(
    radius_mm: f32,
    length_mm: f32,
    segments: u32,
    rings: u32,
    branch_id: u32,
) -> TriMesh {
    let mut mesh = TriMesh::default();
    let segments = segments.max(3);
    let rings = rings.max(1);
    push_tube(
        &mut mesh,
        Vec3::ZERO,
        Vec3::Z,
        Vec3::X,
        radius_mm,
        length_mm,
        segments,
        rings,
        branch_id,
    );
    let top_ring = rings * segments;
    // Bottom (z = 0) faces −z: the fan runs clockwise seen from +z.
    push_cap(
        &mut mesh,
        0,
        segments,
        Vec3::ZERO,
        -Vec3::Z,
        0.0,
        branch_id,
        true,
    );
    push_cap(
        &mut mesh,
        top_ring,
        segments,
        Vec3::Z * length_mm,
        Vec3::Z,
        length_mm,
        branch_id,
        false,
    );
    mesh
}

/// The exact first hit parameter of a ray from inside [`closed_cylinder`]`(radius_mm, length_mm,
/// segments, ..)`: the nearest exit through a side facet plane or a cap plane. `None` when the ray
/// is parallel to everything it could leave through (cannot happen from inside).
pub fn closed_cylinder_exit(
    radius_mm: f32,
    length_mm: f32,
    segments: u32,
    origin: Vec3,
    dir: Vec3,
) -> Option<f64> {
    let segments = segments.max(3);
    let o = origin.as_dvec3();
    let d = dir.as_dvec3();
    let step = std::f64::consts::TAU / f64::from(segments);
    // Facet i spans angles [i·step, (i+1)·step]; its plane is at the apothem R·cos(step/2).
    let apothem = f64::from(radius_mm) * (0.5 * step).cos();
    let mut best = f64::INFINITY;
    for i in 0..segments {
        let mid = (f64::from(i) + 0.5) * step;
        let n = glam::DVec3::new(mid.cos(), mid.sin(), 0.0);
        let nd = n.dot(d);
        if nd > 0.0 {
            best = best.min((apothem - n.dot(o)) / nd);
        }
    }
    if d.z > 0.0 {
        best = best.min((f64::from(length_mm) - o.z) / d.z);
    } else if d.z < 0.0 {
        best = best.min(-o.z / d.z);
    }
    best.is_finite().then_some(best)
}

/// An open-ended tube network: a binary tree of straight tubes, `generations` deep, starting
/// with a trachea-like tube of `radius_mm` × `length_mm` from the origin down −z (LPS
/// "inferior"). Each daughter has 0.78× the radius and 0.8× the length of its parent and
/// leaves its end at ±35° in a plane turned 90° from the parent's; tubes overlap at junctions
/// (not watertight). `segments` and `rings_per_mm` set the tessellation; branch ids count tubes
/// in creation order (parents first).
pub fn tube_network(
    radius_mm: f32,
    length_mm: f32,
    generations: u32,
    segments: u32,
    rings_per_mm: f32,
) -> TriMesh {
    struct Tube {
        start: Vec3,
        axis: Vec3,
        side: Vec3,
        radius: f32,
        length: f32,
        generation: u32,
    }
    let mut mesh = TriMesh::default();
    let mut queue = std::collections::VecDeque::new();
    queue.push_back(Tube {
        start: Vec3::ZERO,
        axis: -Vec3::Z,
        side: Vec3::X,
        radius: radius_mm,
        length: length_mm,
        generation: 0,
    });
    let mut next_id = 0u32;
    while let Some(t) = queue.pop_front() {
        let rings = ((t.length * rings_per_mm).ceil() as u32).max(1);
        push_tube(
            &mut mesh, t.start, t.axis, t.side, t.radius, t.length, segments, rings, next_id,
        );
        next_id += 1;
        if t.generation + 1 >= generations {
            continue;
        }
        let end = t.start + t.axis * t.length;
        // Daughters turn about `side` (so they spread in the plane of axis and side × axis);
        // their own `side` is the parent's turned plane normal: successive planes are 90° apart.
        let turn_axis = t.side;
        for sign in [-1.0f32, 1.0] {
            let rot = Quat::from_axis_angle(turn_axis, sign * 35f32.to_radians());
            let axis = (rot * t.axis).normalize();
            let side = axis.cross(turn_axis).normalize();
            // Start a little inside the parent so the walls overlap instead of leaving a gap.
            queue.push_back(Tube {
                start: end - t.axis * (0.5 * t.radius),
                axis,
                side,
                radius: t.radius * 0.78,
                length: t.length * 0.8,
                generation: t.generation + 1,
            });
        }
    }
    mesh
}

/// A Y bifurcation: a parent tube down −z from the origin and two daughters at ±35° from its
/// end ([`tube_network`] with two generations; branch ids 0, 1, 2). Open-ended, not watertight.
pub fn y_bifurcation(radius_mm: f32, length_mm: f32, segments: u32, rings_per_mm: f32) -> TriMesh {
    tube_network(radius_mm, length_mm, 2, segments, rings_per_mm)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cylinder_is_wound_outward() {
        let mesh = closed_cylinder(5.0, 20.0, 12, 3, 7);
        assert_eq!(mesh.triangle_count(), 12 * 3 * 2 + 2 * 12);
        let centre = Vec3::new(0.0, 0.0, 10.0);
        for t in 0..mesh.triangle_count() {
            let [a, b, c] = mesh.triangle_positions(t);
            let n = (b - a).cross(c - a);
            let mid = (a + b + c) / 3.0;
            assert!(n.dot(mid - centre) > 0.0, "triangle {t} winds inward");
            // The vertex normals agree with the winding.
            let i = mesh.triangles[t][0] as usize;
            assert!(n.dot(mesh.normals[i]) > 0.0);
        }
        assert!(mesh.branch_ids.iter().all(|&b| b == 7));
    }

    #[test]
    fn network_has_the_expected_size() {
        let mesh = tube_network(9.0, 100.0, 4, 32, 0.5);
        // 1 + 2 + 4 + 8 tubes.
        assert_eq!(mesh.branch_ids.iter().max(), Some(&14));
        assert!(mesh.triangle_count() > 32 * 2 * 15);
        assert_eq!(mesh.normals.len(), mesh.positions_mm.len());
    }
}
