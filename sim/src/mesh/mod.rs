//! The airway lumen mesh: a closed, 2-manifold, outward-wound triangle surface of the air
//! inside a bronchial tree, built by [`build`].
//!
//! # Design
//! The surface is the zero set of an implicit field ([`LumenField`], see `sdf.rs`): rounded
//! cones along every centerline segment, joined by a polynomial smooth minimum at each
//! bifurcation (blend radius proportional to the smallest radius meeting there), with C-shaped
//! cartilage rings and a flatter posterior membranous wall in the trachea and main bronchi and
//! a low-amplitude seeded mucosal undulation everywhere. An implicit surface gives smooth
//! bifurcations with no cracks and no internal faces, caps terminal branches for free, and makes
//! "is this centerline point 0.6 radii inside the wall" a question the field itself answers.
//!
//! The zero set is extracted by marching tetrahedra (`extract.rs`) on a sparse set of bricks
//! near the surface, in parallel, with vertices welded by lattice edge. Marching tetrahedra with
//! a consistent six-tetrahedra split of every cube yields a watertight, consistently oriented
//! 2-manifold for any sampled field (the piecewise-linear interpolant's zero set), which the
//! 15-case marching cubes (ambiguous faces) and surface nets (non-manifold vertices) do not. The
//! issue prefers a well-kept crate, and we checked crates.io: `fast-surface-nets` is non-manifold
//! on ambiguous faces and needs chunk-seam handling, `isosurface` and `mcubes` are alpha or
//! unmaintained; so the extractor is written here, in about 500 lines with its own tests.
//!
//! Per vertex the mesh carries the field's outward normal (normalised gradient), the branch
//! whose segment dominates the smooth union there, and surface coordinates
//! `[along_mm, around_rad]` on that branch (see [`FieldSample`]). [`topology::check`] verifies
//! the manifold properties; [`topology::self_intersections`] looks for crossing triangles.
//!
//! Determinism: the field is a pure function of position, bricks are processed in parallel but
//! merged in key order, and no hash map is iterated, so the same tree and parameters give the
//! same mesh, bit for bit, at any thread count.

mod extract;
mod params;
mod sdf;
mod simplify;
pub mod topology;
mod trimesh;

use glam::Vec3;
use rayon::prelude::*;

pub use extract::MeshStats;
pub use params::MeshParams;
pub use sdf::{FieldSample, LumenField};
pub use trimesh::TriMesh;

use crate::anatomy::AirwayTree;

/// Why a mesh could not be built.
#[derive(Debug, thiserror::Error)]
pub enum MeshError {
    /// A parameter is outside its documented range.
    #[error("invalid mesh parameter `{field}` = {value}: allowed {allowed}")]
    InvalidParam {
        /// The `MeshParams` field.
        field: &'static str,
        /// The rejected value, as written.
        value: String,
        /// What is allowed.
        allowed: String,
    },
    /// The tree has no branches.
    #[error("cannot mesh an airway tree with no branches: at least the trachea is required")]
    EmptyTree,
    /// A branch cannot be meshed.
    #[error("cannot mesh branch {branch}: it {reason}")]
    InvalidTree {
        /// The branch id.
        branch: u32,
        /// What is wrong with it.
        reason: String,
    },
    /// The mesh would exceed what 32-bit indices can address.
    #[error("the mesh would have {count} {what}, more than 32-bit indices allow: raise voxel_mm")]
    TooLarge {
        /// What overflowed.
        what: &'static str,
        /// How many there would be.
        count: usize,
    },
    /// The extractor failed to close the surface (a bug: please report the tree and params).
    #[error("internal meshing error at brick {brick:?}: {detail}")]
    Unclosed {
        /// Integer coordinates of the brick.
        brick: [i32; 3],
        /// What went wrong.
        detail: &'static str,
    },
}

/// Builds the lumen mesh of `tree` (deterministic; the undulation seed comes from `tree.seed`).
///
/// ```
/// use bronchosim::anatomy::{AirwayTree, Branch, TreeParams};
/// use bronchosim::mesh::{self, MeshParams};
/// use glam::Vec3;
///
/// let tube = Branch {
///     id: 0, name: Some("Trachea".into()), parent: None, children: vec![], generation: 2,
///     horsfield_order: 1, lobe: None,
///     points_mm: vec![Vec3::ZERO, Vec3::new(0.0, 0.0, -10.0)], radii_mm: vec![2.0, 2.0],
/// };
/// let tree = AirwayTree { seed: 1, params: TreeParams::adult(), branches: vec![tube] };
/// let params = MeshParams { voxel_mm: 0.5, ..MeshParams::default() };
/// let mesh = mesh::build(&tree, &params)?;
/// assert!(mesh::topology::check(&mesh).is_valid());
/// # Ok::<(), mesh::MeshError>(())
/// ```
pub fn build(tree: &AirwayTree, params: &MeshParams) -> Result<TriMesh, MeshError> {
    build_with_stats(tree, params).map(|(mesh, _)| mesh)
}

/// [`build`], also returning the extraction counters (bricks, field evaluations, ...).
pub fn build_with_stats(
    tree: &AirwayTree,
    params: &MeshParams,
) -> Result<(TriMesh, MeshStats), MeshError> {
    let field = LumenField::new(tree, params)?;
    let raw = extract::extract(&field)?;
    let mut stats = raw.stats;
    stats.extracted_triangles = raw.triangles.len();
    let (positions, triangles) =
        if params.simplify_error_fraction > 0.0 && params.simplify_max_error_mm > 0.0 {
            // The tolerance near a vertex: a fraction of the thinnest airway in its cell.
            let tolerance_mm: Vec<f32> = raw
                .radii_mm
                .iter()
                .map(|&r| (params.simplify_error_fraction * r).min(params.simplify_max_error_mm))
                .collect();
            let settings = simplify::Settings {
                region_mm: 4.0 * field.cell_mm(),
                max_edge_mm: 8.0 * params.voxel_mm,
            };
            simplify::simplify(raw.positions, raw.triangles, &tolerance_mm, settings)
        } else {
            (raw.positions, raw.triangles)
        };
    let mesh = with_attributes(&field, positions, triangles);
    Ok((mesh, stats))
}

/// Computes normals, branch ids and surface coordinates at every vertex.
fn with_attributes(field: &LumenField, positions: Vec<Vec3>, triangles: Vec<[u32; 3]>) -> TriMesh {
    // Area-weighted face normals: the fallback where the field gradient vanishes.
    let mut face_normals = vec![Vec3::ZERO; positions.len()];
    for t in &triangles {
        let [a, b, c] = t.map(|i| positions[i as usize]);
        let n = (b - a).cross(c - a);
        for &i in t {
            face_normals[i as usize] += n;
        }
    }
    let attrs: Vec<(Vec3, u32, [f32; 2])> = positions
        .par_iter()
        .zip(face_normals.par_iter())
        .map(|(&p, &fallback)| {
            let s = field.sample(p);
            let mut n = field.normal(p);
            if n == Vec3::ZERO {
                n = fallback.normalize_or_zero();
            }
            (n, s.branch, [s.along_mm, s.around_rad])
        })
        .collect();
    let mut mesh = TriMesh {
        positions_mm: positions,
        normals: Vec::with_capacity(attrs.len()),
        branch_ids: Vec::with_capacity(attrs.len()),
        surface_coords: Vec::with_capacity(attrs.len()),
        triangles,
    };
    for (n, b, uv) in attrs {
        mesh.normals.push(n);
        mesh.branch_ids.push(b);
        mesh.surface_coords.push(uv);
    }
    mesh
}

#[cfg(test)]
mod tests;
