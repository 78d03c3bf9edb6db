//! # bronchosim — the simulated world
//!
//! Procedurally grown human bronchial trees, their lumen meshes, bronchoscope cameras, renderers
//! and the files that carry them. See `DESIGN.md` for the data flow; the main types are
//!
//! - [`anatomy::AirwayTree`], grown by [`anatomy::grow`] from [`anatomy::TreeParams`] and a seed;
//! - [`mesh::TriMesh`], the watertight lumen surface built by [`mesh::build`];
//! - [`airway::Airway`], tree + mesh + spatial queries, saved and loaded as a folder.
//!
//! Conventions: world = LPS millimetres with the origin at the main carina; camera = OpenCV;
//! poses are `world_from_camera`; every random draw comes from [`seed::stream`].
//!
//! ```
//! use bronchosim::anatomy::{grow, TreeParams};
//!
//! // A patient's bronchial tree, the same for the same seed on every machine.
//! let tree = grow(&TreeParams::adult(), 7)?;
//! let rb1 = tree.branch_by_name("RB1").expect("every tree has the apical segmental bronchus");
//! let path: Vec<_> = tree
//!     .path_from_root(rb1.id)
//!     .iter()
//!     .filter_map(|id| tree.branch(*id)?.name.clone())
//!     .collect();
//! assert_eq!(path[..3], ["Trachea", "RMB", "RUL"]);
//! assert_eq!(path.last().map(String::as_str), Some("RB1"));
//! # Ok::<(), bronchosim::anatomy::AnatomyError>(())
//! ```

pub mod airway;
pub mod anatomy;
pub mod artifacts;
pub mod camera;
pub mod dataset;
pub mod flight;
#[cfg(feature = "gpu")]
pub mod gpu;
pub mod images;
pub mod labels;
pub mod mesh;
pub mod pose;
pub mod raycast;
pub mod render;
pub mod seed;
