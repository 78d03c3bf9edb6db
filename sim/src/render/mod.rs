//! The virtual bronchoscope: a [`Scene`] (mesh, BVH, appearance, mucosa texture) rendered by the
//! CPU reference renderer into a [`Frame`] of RGB, depth, normals and branch ids, plus the
//! tracker's allocation-free depth fast path ([`DepthRenderer`]).
//!
//! Channel conventions (every channel uses exactly the camera's lens model):
//! - `depth_mm`: z of the hit in the camera frame, millimetres, f32; **0 where nothing is hit**
//!   (no valid ray, or nothing between `near_mm` and `far_mm`, which clip on z like a
//!   rasteriser's planes).
//! - `normals_camera`: the unit surface normal facing into the lumen (the mesh's outward normal
//!   negated, barycentric-interpolated), in the camera frame; `[0, 0, 0]` where nothing is hit.
//! - `branch_ids`: the branch of the hit triangle's corner with the largest barycentric weight
//!   (first corner on ties); [`Frame::NO_BRANCH`] (`u16::MAX`) where nothing is hit.
//! - `rgb`: 8-bit sRGB, black where nothing is hit. See [`shading`] for the light model.
//!
//! ```
//! use bronchosim::camera::Camera;
//! use bronchosim::pose::Pose;
//! use bronchosim::raycast::shapes::closed_cylinder;
//! use bronchosim::render::{Appearance, Channels, CpuRenderer, MucosaTexture, Scene};
//! use glam::Vec3;
//!
//! let scene = Scene::new(closed_cylinder(8.0, 80.0, 64, 40, 0), Appearance::default(), MucosaTexture::flat())?;
//! let renderer = CpuRenderer::new(&Camera::default_bronchoscope().scaled(64, 64)?)?;
//! let pose = Pose::looking(Vec3::new(0.0, 0.0, 5.0), Vec3::Z, Vec3::Y).expect("valid");
//! let frame = renderer.render(&scene, &pose, Channels::ALL);
//! assert!(frame.depth_mm[32 * 64 + 32] > 70.0); // the far cap, straight ahead
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod cpu;
pub mod shading;
mod srgb8;
pub mod texture;

pub use cpu::{CpuRenderer, DepthRenderer};
pub use shading::Appearance;
pub(crate) use srgb8::linear_to_srgb8;
pub use texture::{MucosaTexture, TextureParams};

use crate::airway::Airway;
use crate::anatomy::AirwayTree;
use crate::camera::CameraError;
use crate::mesh::TriMesh;
use crate::raycast::{Bvh, RaycastError};

/// Why a scene could not be made or a frame rendered.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// A shading or texture parameter is outside its range.
    #[error("invalid render parameter `{field}` = {value}: allowed {allowed}")]
    InvalidParam {
        /// The field of [`Appearance`] or [`TextureParams`].
        field: &'static str,
        /// The rejected value, as written.
        value: String,
        /// What is allowed.
        allowed: String,
    },
    /// A per-vertex array of the mesh does not have one entry per vertex.
    #[error("mesh field `{field}` has {len} entries: must have one per vertex ({vertices})")]
    MeshArrayLength {
        /// The [`TriMesh`] field.
        field: &'static str,
        /// Its length.
        len: usize,
        /// The vertex count.
        vertices: usize,
    },
    /// A branch id does not fit the 16-bit id channel.
    #[error("mesh vertex {vertex} has branch id {id}: allowed 0..65535 (65535 means no hit)")]
    BranchIdTooLarge {
        /// The vertex.
        vertex: usize,
        /// Its branch id.
        id: u32,
    },
    /// The BVH could not be built.
    #[error(transparent)]
    Raycast(#[from] RaycastError),
    /// The camera is invalid.
    #[error(transparent)]
    Camera(#[from] CameraError),
    /// A caller's buffer has the wrong size.
    #[error("buffer `{buffer}` has {len} entries: must have {expected} (width × height)")]
    BufferSize {
        /// Which buffer.
        buffer: &'static str,
        /// Its length.
        len: usize,
        /// The pixel count.
        expected: usize,
    },
}

/// What a renderer draws: the mesh with its BVH, how the wall looks, and which branches show
/// cartilage rings.
#[derive(Clone, Debug)]
pub struct Scene {
    /// The lumen surface.
    pub mesh: TriMesh,
    /// The hierarchy over `mesh`.
    pub bvh: Bvh,
    /// Shading parameters.
    pub appearance: Appearance,
    /// The baked mucosa pattern.
    pub texture: MucosaTexture,
    /// Cartilage ring strength per branch id (`[0, 1]`; missing entries are 0).
    pub cartilage_by_branch: Vec<f32>,
}

/// Ring strengths by Weibel generation: the trachea's C rings are the clearest, the main bronchi
/// keep them, lobar bronchi show irregular plates, and smaller airways a smooth wall.
const CARTILAGE_BY_GENERATION: [f32; 3] = [1.0, 0.8, 0.35];

impl Scene {
    /// A scene without cartilage rings. Checks the mesh's per-vertex arrays and 16-bit branch
    /// ids, the appearance, and builds the BVH.
    pub fn new(
        mesh: TriMesh,
        appearance: Appearance,
        texture: MucosaTexture,
    ) -> Result<Scene, RenderError> {
        Scene::checked(mesh, None, appearance, texture)
    }

    /// A scene of `airway`'s mesh, like [`Scene::new`], that reuses the airway's wall BVH
    /// instead of building the same tree again ([`Bvh::new`] is deterministic, so the scene is
    /// the one `Scene::new(airway.mesh().clone(), ..)` gives; the build is most of its cost).
    pub fn of_airway(
        airway: &Airway,
        appearance: Appearance,
        texture: MucosaTexture,
    ) -> Result<Scene, RenderError> {
        Scene::checked(
            airway.mesh().clone(),
            airway.wall_bvh().cloned(),
            appearance,
            texture,
        )
    }

    /// Checks the scene's parts; builds the BVH unless `bvh` (built from `mesh`) is given.
    fn checked(
        mesh: TriMesh,
        bvh: Option<Bvh>,
        appearance: Appearance,
        texture: MucosaTexture,
    ) -> Result<Scene, RenderError> {
        appearance.validate()?;
        let vertices = mesh.positions_mm.len();
        for (field, len) in [
            ("normals", mesh.normals.len()),
            ("branch_ids", mesh.branch_ids.len()),
            ("surface_coords", mesh.surface_coords.len()),
        ] {
            if len != vertices {
                return Err(RenderError::MeshArrayLength {
                    field,
                    len,
                    vertices,
                });
            }
        }
        if let Some((vertex, &id)) = mesh
            .branch_ids
            .iter()
            .enumerate()
            .find(|&(_, &id)| id >= u32::from(Frame::NO_BRANCH))
        {
            return Err(RenderError::BranchIdTooLarge { vertex, id });
        }
        if texture.texels.len() != texture.along_texels as usize * texture.around_texels as usize
            || texture.texels.is_empty()
            || texture.along_period_mm.is_nan()
            || texture.along_period_mm <= 0.0
        {
            return Err(RenderError::InvalidParam {
                field: "texture",
                value: format!(
                    "{}×{} texels, {} stored, period {} mm",
                    texture.along_texels,
                    texture.around_texels,
                    texture.texels.len(),
                    texture.along_period_mm
                ),
                allowed: "along × around texels stored and a period > 0".into(),
            });
        }
        let bvh = match bvh {
            Some(bvh) => bvh,
            None => Bvh::new(&mesh)?,
        };
        Ok(Scene {
            mesh,
            bvh,
            appearance,
            texture,
            cartilage_by_branch: Vec::new(),
        })
    }

    /// Sets cartilage rings from the tree's generations (trachea 1.0, main bronchi 0.8, lobar
    /// 0.35, none beyond); the mesh's branch ids are the tree's.
    pub fn with_cartilage_from_tree(mut self, tree: &AirwayTree) -> Scene {
        self.cartilage_by_branch = tree
            .branches
            .iter()
            .map(|b| {
                CARTILAGE_BY_GENERATION
                    .get(b.generation as usize)
                    .copied()
                    .unwrap_or(0.0)
            })
            .collect();
        self
    }

    /// Ring strength of a branch (0 when unknown).
    pub fn cartilage(&self, branch_id: u32) -> f32 {
        self.cartilage_by_branch
            .get(branch_id as usize)
            .copied()
            .unwrap_or(0.0)
    }
}

/// Which optional channels to render (depth is always rendered). Disabled channels are left
/// empty in the [`Frame`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Channels {
    /// 8-bit sRGB colour.
    pub rgb: bool,
    /// Camera-frame normals.
    pub normals: bool,
    /// Branch ids.
    pub branch_ids: bool,
}

impl Channels {
    /// Every channel.
    pub const ALL: Channels = Channels {
        rgb: true,
        normals: true,
        branch_ids: true,
    };
    /// Depth only.
    pub const DEPTH: Channels = Channels {
        rgb: false,
        normals: false,
        branch_ids: false,
    };
}

/// One rendered view, row-major (`v * width + u`). See the module docs for each channel's
/// meaning and no-hit value.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Frame {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// 8-bit sRGB (empty if not rendered).
    pub rgb: Vec<[u8; 3]>,
    /// Camera-frame z of the hit, mm; 0 = no hit.
    pub depth_mm: Vec<f32>,
    /// Lumen-facing unit normals in the camera frame; zero = no hit (empty if not rendered).
    pub normals_camera: Vec<[f32; 3]>,
    /// Branch of the hit; [`Frame::NO_BRANCH`] = no hit (empty if not rendered).
    pub branch_ids: Vec<u16>,
}

impl Frame {
    /// The branch id of pixels that hit nothing.
    pub const NO_BRANCH: u16 = u16::MAX;

    /// FNV-1a (64-bit) over the depth channel's f32 bits (little-endian) then the RGB bytes: the
    /// frame hash the determinism goldens compare.
    pub fn fnv1a(&self) -> u64 {
        const OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
        const PRIME: u64 = 0x0000_0100_0000_01b3;
        let mut h = OFFSET;
        let mut eat = |b: u8| {
            h ^= u64::from(b);
            h = h.wrapping_mul(PRIME);
        };
        for d in &self.depth_mm {
            d.to_bits().to_le_bytes().into_iter().for_each(&mut eat);
        }
        for px in &self.rgb {
            px.iter().copied().for_each(&mut eat);
        }
        h
    }

    /// The RGB channel as an image (`None` if it was not rendered).
    pub fn rgb_image(&self) -> Option<image::RgbImage> {
        let bytes: Vec<u8> = self.rgb.iter().flatten().copied().collect();
        image::RgbImage::from_raw(self.width, self.height, bytes)
    }
}

#[cfg(test)]
mod tests;
