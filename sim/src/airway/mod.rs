//! The airway world: a bronchial tree and its lumen mesh, with the spatial queries the tracker
//! and the flights use, saved and loaded as a folder of files.
//!
//! [`Airway::new`] checks the tree and the mesh once and builds two hierarchies: one over every
//! centerline segment, so [`Airway::nearest_centerline`] is an exact nearest-point search that
//! allocates nothing, and a [`crate::raycast::Bvh`] over the mesh triangles for
//! [`Airway::inside`] and the wall distances. Everything is in the LPS world frame, millimetres.
//!
//! A folder holds three files (see DESIGN.md "File formats"):
//! - [`json::FILE_NAME`] (`airway.json`): the tree, read back exactly;
//! - [`ply::FILE_NAME`] (`airway.ply`): the mesh in LPS millimetres, read back exactly;
//! - [`glb::FILE_NAME`] (`airway.glb`): mesh and centerlines for glTF viewers (metres, Y-up),
//!   written only.
//!
//! ```
//! use bronchosim::airway::Airway;
//! use bronchosim::anatomy::{AirwayTree, Branch, TreeParams};
//! use bronchosim::mesh::TriMesh;
//! use glam::Vec3;
//!
//! let trachea = Branch {
//!     id: 0,
//!     name: Some("Trachea".to_owned()),
//!     parent: None,
//!     children: vec![],
//!     generation: 0,
//!     horsfield_order: 1,
//!     lobe: None,
//!     points_mm: vec![Vec3::new(0.0, 0.0, 100.0), Vec3::ZERO],
//!     radii_mm: vec![9.0, 8.0],
//! };
//! let tree = AirwayTree { seed: 1, params: TreeParams::adult(), branches: vec![trachea] };
//! let airway = Airway::new(tree, TriMesh::default())?;
//! let hit = airway.nearest_centerline(Vec3::new(3.0, 0.0, 50.0)).expect("finite point");
//! assert_eq!(hit.branch, 0);
//! assert!((hit.distance_mm - 3.0).abs() < 1e-5);
//! assert!((hit.radius_mm - 8.5).abs() < 1e-5);
//! # Ok::<(), bronchosim::airway::AirwayError>(())
//! ```

#[cfg(test)]
mod fixtures;
pub mod glb;
pub mod json;
pub mod ply;
mod query;
mod validate;

use std::path::{Path, PathBuf};

use glam::Vec3;

use crate::anatomy::{AirwayTree, BranchId};
use crate::mesh::TriMesh;
use crate::raycast::{Bvh, ClosestPoint, RaycastError};

pub use query::CenterlineHit;
use query::CenterlineIndex;

/// How far past its radius a point may lie from a branch centerline and still count as inside
/// that branch in [`Airway::branch_at`], as a fraction of the radius. The lumen bulges beyond
/// the centerline radius where branches blend at bifurcations and where the mucosa undulates;
/// 0.25 covers both without claiming points that are clearly in a neighbouring branch.
pub const BRANCH_TOLERANCE: f32 = 0.25;

/// Why an airway could not be built, saved or loaded.
#[derive(Debug, thiserror::Error)]
pub enum AirwayError {
    /// The path given to [`Airway::load`] is a file, not a folder.
    #[error(
        "must be an airway folder (airway.json + airway.ply, as `bronchosim grow --out DIR` \
         writes it), but this is a file: {}",
        path.display()
    )]
    NotAFolder {
        /// The path that was given.
        path: PathBuf,
    },
    /// A file that [`Airway::load`] needs does not exist.
    #[error("missing airway file (write the folder with `bronchosim grow --out DIR`): {}", path.display())]
    Missing {
        /// The file that was looked for.
        path: PathBuf,
    },
    /// Reading, writing or renaming a file failed.
    #[error("cannot {action} airway file ({source}): {}", path.display())]
    Io {
        /// What was being done: `read`, `write`, `create folder for`, ...
        action: &'static str,
        /// The file concerned.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// `airway.json` is not JSON, or a field has the wrong type or is missing.
    #[error("corrupt airway JSON at `{field}` ({message}): {}", path.display())]
    Json {
        /// The path of the offending field, e.g. `branches[3].radii_mm[2]` (`.` for the root).
        field: String,
        /// What the JSON parser said, with line and column.
        message: String,
        /// The file.
        path: PathBuf,
    },
    /// `airway.json` declares a schema this version does not read.
    #[error("unsupported airway schema `{found}` in field `schema`: expected `{expected}`: {}", path.display())]
    Schema {
        /// The schema string found in the file.
        found: String,
        /// The schema string this version reads.
        expected: &'static str,
        /// The file.
        path: PathBuf,
    },
    /// A file parsed, but a field breaks an invariant (ids, parent/children, lengths, finite
    /// values, index ranges).
    #[error("invalid airway field `{field}`: {reason}: {}", path.display())]
    InvalidField {
        /// The offending field, e.g. `branches[3].children[0]` or `vertex[17].nx`.
        field: String,
        /// What is wrong and what is allowed.
        reason: String,
        /// The file.
        path: PathBuf,
    },
    /// `airway.ply` is not a binary little-endian PLY with the airway's vertex and face layout,
    /// or it ends early.
    #[error("corrupt airway PLY ({detail}): {}", path.display())]
    Ply {
        /// What is wrong, naming the header line, element or property.
        detail: String,
        /// The file.
        path: PathBuf,
    },
    /// A tree or mesh given to [`Airway::new`] breaks an invariant.
    #[error("invalid airway `{field}`: {reason}")]
    Invalid {
        /// The offending field, e.g. `tree.branches[3].parent` or `mesh.triangles[8]`.
        field: String,
        /// What is wrong and what is allowed.
        reason: String,
    },
}

/// A named branch as the tracker's landmark term sees it (one landmark per named branch, as in
/// PANSv2): its id, name and centerline.
#[derive(Clone, Debug, PartialEq)]
pub struct Landmark {
    /// The branch.
    pub branch: BranchId,
    /// Its anatomical name (`"RB1"`, `"LB6"`, ...).
    pub name: String,
    /// Its centerline points, proximal to distal, LPS millimetres.
    pub points_mm: Vec<Vec3>,
}

/// A bronchial tree and its lumen mesh, checked for consistency, with spatial indices for fast
/// queries: a hierarchy over the centerline segments, and a [`Bvh`] over the mesh triangles for
/// the wall queries. Fields are private so that the indices can never go stale; take the parts
/// back with [`Airway::into_parts`].
#[derive(Clone, Debug)]
pub struct Airway {
    tree: AirwayTree,
    mesh: TriMesh,
    centerlines: CenterlineIndex,
    /// `None` when the mesh has no triangles (a centerline-only airway).
    wall: Option<Bvh>,
    landmarks: Vec<Landmark>,
}

impl Airway {
    /// Checks `tree` and `mesh` and builds the spatial indices.
    ///
    /// The tree must be non-empty with `branches[i].id == i`, parents before children, parent and
    /// children lists that agree, generations that follow the parents, at least two centerline
    /// points per branch, one radius per point, and finite coordinates and positive radii. The
    /// mesh may be empty (wall queries then answer nothing); otherwise its per-vertex arrays must
    /// have one entry per vertex, normals must be unit length, branch ids must name tree
    /// branches and triangle indices must name vertices.
    pub fn new(tree: AirwayTree, mesh: TriMesh) -> Result<Self, AirwayError> {
        validate::tree(&tree).map_err(|issue| issue.into_error("tree."))?;
        validate::mesh(&mesh, tree.branches.len()).map_err(|issue| issue.into_error("mesh."))?;
        let centerlines = CenterlineIndex::build(&tree);
        let wall = match Bvh::new(&mesh) {
            Ok(bvh) => Some(bvh),
            Err(RaycastError::EmptyMesh) => None,
            Err(other) => {
                return Err(AirwayError::Invalid {
                    field: "mesh".to_owned(),
                    reason: other.to_string(),
                });
            }
        };
        let landmarks = tree
            .named_branches()
            .filter_map(|b| {
                Some(Landmark {
                    branch: b.id,
                    name: b.name.clone()?,
                    points_mm: b.points_mm.clone(),
                })
            })
            .collect();
        Ok(Self {
            tree,
            mesh,
            centerlines,
            wall,
            landmarks,
        })
    }

    /// The bronchial tree.
    pub fn tree(&self) -> &AirwayTree {
        &self.tree
    }

    /// The lumen mesh (LPS millimetres).
    pub fn mesh(&self) -> &TriMesh {
        &self.mesh
    }

    /// The triangle hierarchy over the mesh (`None` for a mesh without triangles), for callers
    /// that ray-cast the same mesh and need not build their own.
    pub fn wall_bvh(&self) -> Option<&Bvh> {
        self.wall.as_ref()
    }

    /// Gives the tree and the mesh back, dropping the indices.
    pub fn into_parts(self) -> (AirwayTree, TriMesh) {
        (self.tree, self.mesh)
    }

    /// One landmark per named branch, in id order.
    pub fn landmarks(&self) -> &[Landmark] {
        &self.landmarks
    }

    /// The exact nearest point to `p_mm` over every centerline segment of every branch. Ties
    /// (a point equidistant from two segments, e.g. nearest to a shared joint) go to the segment
    /// that comes first in branch-id, then point order. `None` only when `p_mm` is not finite.
    /// Allocation-free; about 0.4 µs of CPU time per call on a grown adult tree on the shared
    /// 2-core development machine (`cargo bench -p bronchosim --bench airway`).
    pub fn nearest_centerline(&self, p_mm: Vec3) -> Option<CenterlineHit> {
        self.centerlines.nearest(p_mm)
    }

    /// Distance from `p_mm` to the nearest centerline point, millimetres; `None` only when
    /// `p_mm` is not finite.
    pub fn distance_to_centerline_mm(&self, p_mm: Vec3) -> Option<f32> {
        self.nearest_centerline(p_mm).map(|hit| hit.distance_mm)
    }

    /// The branch whose lumen contains `p_mm`, with [`BRANCH_TOLERANCE`]. See
    /// [`Airway::branch_at_with_tolerance`].
    pub fn branch_at(&self, p_mm: Vec3) -> Option<BranchId> {
        self.branch_at_with_tolerance(p_mm, BRANCH_TOLERANCE)
    }

    /// The branch whose lumen contains `p_mm`: among centerline points whose distance from
    /// `p_mm` is at most their interpolated radius × (1 + `tolerance`), the nearest one's branch
    /// (so at a bifurcation the point goes to the daughter whose lumen it is in, not to whichever
    /// centerline happens to be nearest). When no centerline is that close but `p_mm` is inside
    /// the mesh (a wide blend at a bifurcation, a bulge of the wall), the nearest centerline's
    /// branch. `None` outside the lumen, when `tolerance` is negative or not finite, or when
    /// `p_mm` is not finite.
    pub fn branch_at_with_tolerance(&self, p_mm: Vec3, tolerance: f32) -> Option<BranchId> {
        if !(tolerance.is_finite() && tolerance >= 0.0) {
            return None;
        }
        if let Some(hit) = self.centerlines.nearest_within_lumen(p_mm, 1.0 + tolerance) {
            return Some(hit.branch);
        }
        if self.inside(p_mm) {
            return self.nearest_centerline(p_mm).map(|hit| hit.branch);
        }
        None
    }

    /// True when `p_mm` is inside the lumen mesh (ray-crossing parity, majority of three
    /// directions; meaningful for the watertight meshes `mesh::build` makes). False for a mesh
    /// without triangles and for non-finite points.
    pub fn inside(&self, p_mm: Vec3) -> bool {
        p_mm.is_finite() && self.wall.as_ref().is_some_and(|bvh| bvh.inside(p_mm))
    }

    /// The wall point nearest to `p_mm`, with its triangle and distance. `None` for a mesh
    /// without triangles or a non-finite point.
    pub fn nearest_wall(&self, p_mm: Vec3) -> Option<ClosestPoint> {
        if !p_mm.is_finite() {
            return None;
        }
        self.wall.as_ref().map(|bvh| bvh.closest_point(p_mm))
    }

    /// Distance from `p_mm` to the nearest wall point, millimetres, whichever side of the wall
    /// `p_mm` is on (see [`Airway::signed_distance_to_wall_mm`]). `None` for a mesh without
    /// triangles or a non-finite point.
    pub fn distance_to_wall_mm(&self, p_mm: Vec3) -> Option<f32> {
        self.nearest_wall(p_mm).map(|c| c.distance_mm)
    }

    /// Distance to the wall, positive inside the lumen and negative outside it: how much room a
    /// camera at `p_mm` has. `None` for a mesh without triangles or a non-finite point.
    pub fn signed_distance_to_wall_mm(&self, p_mm: Vec3) -> Option<f32> {
        let d = self.distance_to_wall_mm(p_mm)?;
        Some(if self.inside(p_mm) { d } else { -d })
    }

    /// Writes `airway.json`, `airway.ply` and `airway.glb` into `dir` (created if missing).
    /// An airway without mesh triangles is refused, since [`Airway::load`] would refuse the
    /// folder.
    ///
    /// Each file is encoded in memory, written beside its final name and renamed into place, so
    /// a failure leaves no half-written file under a final name. The same airway always gives
    /// byte-identical files.
    pub fn save(&self, dir: &Path) -> Result<(), AirwayError> {
        if self.mesh.triangle_count() == 0 {
            return Err(AirwayError::Invalid {
                field: "mesh.triangles".to_owned(),
                reason: "an airway folder needs a lumen mesh with at least one triangle (a \
                         centerline-only airway cannot be saved)"
                    .to_owned(),
            });
        }
        let files = [
            (json::FILE_NAME, json::encode(&self.tree)),
            (ply::FILE_NAME, ply::encode(&self.mesh)),
            (glb::FILE_NAME, glb::encode(self)?),
        ];
        std::fs::create_dir_all(dir).map_err(|source| AirwayError::Io {
            action: "create the folder for",
            path: dir.to_path_buf(),
            source,
        })?;
        let mut written = Vec::new();
        for (name, bytes) in &files {
            let tmp = dir.join(format!(".{name}.partial"));
            if let Err(source) = std::fs::write(&tmp, bytes) {
                let _ = std::fs::remove_file(&tmp);
                for done in &written {
                    let _ = std::fs::remove_file(done);
                }
                return Err(AirwayError::Io {
                    action: "write",
                    path: tmp,
                    source,
                });
            }
            written.push(tmp);
        }
        for (k, ((name, _), tmp)) in files.iter().zip(&written).enumerate() {
            let path = dir.join(name);
            if let Err(source) = std::fs::rename(tmp, &path) {
                for rest in &written[k..] {
                    let _ = std::fs::remove_file(rest);
                }
                return Err(AirwayError::Io {
                    action: "rename into place",
                    path,
                    source,
                });
            }
        }
        Ok(())
    }

    /// Reads a folder written by [`Airway::save`]: the tree from `airway.json` and the mesh from
    /// `airway.ply` (the glb is for viewers and is not read). The result equals the saved
    /// airway exactly. Errors name the file and the field.
    ///
    /// Unlike [`Airway::new`], a folder must hold a lumen mesh with at least one triangle:
    /// every reader of a folder (render, generate, run, track) needs the wall, and a face-less
    /// `airway.ply` is a broken export, better refused here, naming the file, than met later as
    /// an empty scene.
    pub fn load(dir: &Path) -> Result<Self, AirwayError> {
        if dir.is_file() {
            return Err(AirwayError::NotAFolder {
                path: dir.to_path_buf(),
            });
        }
        let json_path = dir.join(json::FILE_NAME);
        let ply_path = dir.join(ply::FILE_NAME);
        let tree = json::decode(&read_file(&json_path)?, &json_path)?;
        let mesh = ply::decode(&read_file(&ply_path)?, &ply_path)?;
        if mesh.triangle_count() == 0 {
            return Err(AirwayError::Ply {
                detail: format!(
                    "element face 0: the lumen mesh has no triangles ({} vertices); allowed: \
                     at least one triangle",
                    mesh.vertex_count()
                ),
                path: ply_path,
            });
        }
        validate::mesh(&mesh, tree.branches.len())
            .map_err(|issue| issue.into_file_error(&ply_path))?;
        Self::new(tree, mesh)
    }
}

/// Reads a whole file, telling a missing file apart from other failures.
fn read_file(path: &Path) -> Result<Vec<u8>, AirwayError> {
    std::fs::read(path).map_err(|source| {
        if source.kind() == std::io::ErrorKind::NotFound {
            AirwayError::Missing {
                path: path.to_path_buf(),
            }
        } else {
            AirwayError::Io {
                action: "read",
                path: path.to_path_buf(),
                source,
            }
        }
    })
}

#[cfg(test)]
mod tests;
