//! The airway lumen mesh.

mod trimesh;

pub use trimesh::TriMesh;
