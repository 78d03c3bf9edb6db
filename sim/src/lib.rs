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

pub mod anatomy;
pub mod artifacts;
pub mod flight;
pub mod mesh;
pub mod pose;
pub mod seed;
