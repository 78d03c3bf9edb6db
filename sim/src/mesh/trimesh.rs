//! The triangle mesh type shared by meshing, rendering and file I/O.

use glam::Vec3;

/// An indexed triangle mesh of the airway lumen surface in LPS world millimetres.
///
/// Triangles wind counter-clockwise seen from outside the lumen, so
/// `(b - a).cross(c - a)` points out of the airway into the wall, like `normals`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TriMesh {
    /// Vertex positions, LPS world millimetres.
    pub positions_mm: Vec<Vec3>,
    /// Unit vertex normals pointing out of the lumen.
    pub normals: Vec<Vec3>,
    /// The branch each vertex belongs to (the nearest centerline's branch).
    pub branch_ids: Vec<u32>,
    /// Surface coordinates for texturing: `[along_mm, around_rad]`, the arc length along the
    /// vertex's branch centerline and the angle around it in `[0, 2π)`.
    pub surface_coords: Vec<[f32; 2]>,
    /// Vertex indices of each triangle.
    pub triangles: Vec<[u32; 3]>,
}

impl TriMesh {
    /// Number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    /// Number of vertices.
    pub fn vertex_count(&self) -> usize {
        self.positions_mm.len()
    }

    /// The three corner positions of triangle `t`.
    pub fn triangle_positions(&self, t: usize) -> [Vec3; 3] {
        let [a, b, c] = self.triangles[t];
        [
            self.positions_mm[a as usize],
            self.positions_mm[b as usize],
            self.positions_mm[c as usize],
        ]
    }

    /// Axis-aligned bounds `(min, max)` of all vertices; `None` for an empty mesh.
    pub fn bounds_mm(&self) -> Option<(Vec3, Vec3)> {
        let first = *self.positions_mm.first()?;
        Some(
            self.positions_mm
                .iter()
                .fold((first, first), |(lo, hi), p| (lo.min(*p), hi.max(*p))),
        )
    }
}
