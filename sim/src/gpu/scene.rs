//! The scene on the GPU: the BVH's two arrays as they are, the mesh's vertex indices, the
//! vertices' shading attributes and the mucosa texture, uploaded once and shared by every
//! renderer.

use wgpu::util::DeviceExt;

use super::{GpuContext, GpuError};
use crate::render::{Appearance, Scene};

/// Words (u32) per uploaded BVH node: `BvhNode` is `[f32; 3], u32, [f32; 3], u32`.
const NODE_WORDS: usize = 8;
/// Words per uploaded triangle: `BvhTriangle` is three `[f32; 3]` corners, each followed by a
/// `u32` (source triangle index, padding, padding).
const TRIANGLE_WORDS: usize = 12;
/// Words per uploaded vertex: normal, branch id, surface coords, cartilage, padding.
const VERTEX_WORDS: usize = 8;

/// A [`Scene`] uploaded to a device: read-only storage buffers that any number of
/// [`super::GpuRenderer`]s (one per camera) bind. Upload once per airway; per frame only the
/// poses travel.
#[derive(Debug)]
pub struct GpuScene {
    pub(super) nodes: wgpu::Buffer,
    pub(super) triangles: wgpu::Buffer,
    pub(super) indices: wgpu::Buffer,
    pub(super) vertices: wgpu::Buffer,
    pub(super) texels: wgpu::Buffer,
    pub(super) appearance: Appearance,
    pub(super) texture_along: u32,
    pub(super) texture_around: u32,
    pub(super) along_period_mm: f32,
    triangle_count: usize,
}

impl GpuScene {
    /// Uploads `scene` (mesh, BVH, appearance, texture, cartilage) to `context`'s device.
    ///
    /// Checks what the shader relies on, since [`Scene`]'s fields are public: per-vertex arrays
    /// of one length, indices in range, a non-empty BVH whose triangles exist, and a texture of
    /// `along × around` texels. Fails with [`GpuError::TooLarge`] when a buffer exceeds the
    /// device's storage-buffer limit.
    pub fn new(context: &GpuContext, scene: &Scene) -> Result<GpuScene, GpuError> {
        let words = SceneWords::new(scene)?;
        let device = &context.device;
        let limit = storage_limit(&context.limits);
        let upload = |what: &'static str, data: &[u32]| -> Result<wgpu::Buffer, GpuError> {
            let bytes = (data.len() * 4) as u64;
            if bytes > limit {
                return Err(GpuError::TooLarge {
                    what,
                    needed_bytes: bytes,
                    limit_bytes: limit,
                });
            }
            Ok(
                device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: Some(what),
                    contents: bytemuck::cast_slice(data),
                    usage: wgpu::BufferUsages::STORAGE,
                }),
            )
        };
        let scope = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let nodes = upload("BVH nodes", &words.nodes)?;
        let triangles = upload("BVH triangles", &words.triangles)?;
        let indices = upload("mesh indices", &words.indices)?;
        let vertices = upload("mesh vertices", &words.vertices)?;
        let texels = upload("mucosa texture", &words.texels)?;
        if let Some(error) = pollster::block_on(scope.pop()) {
            return Err(GpuError::Wgpu {
                during: "uploading the scene",
                message: error.to_string(),
            });
        }
        Ok(GpuScene {
            nodes,
            triangles,
            indices,
            vertices,
            texels,
            appearance: scene.appearance.clone(),
            texture_along: scene.texture.along_texels,
            texture_around: scene.texture.around_texels,
            along_period_mm: scene.texture.along_period_mm,
            triangle_count: scene.mesh.triangles.len(),
        })
    }

    /// Number of mesh triangles uploaded.
    pub fn triangle_count(&self) -> usize {
        self.triangle_count
    }

    /// The appearance renderers start with.
    pub fn appearance(&self) -> &Appearance {
        &self.appearance
    }
}

/// The largest storage buffer the device binds.
pub(super) fn storage_limit(limits: &wgpu::Limits) -> u64 {
    limits
        .max_storage_buffer_binding_size
        .min(limits.max_buffer_size)
}

/// The scene flattened into the shader's u32 words (f32 as bits), checked.
struct SceneWords {
    nodes: Vec<u32>,
    triangles: Vec<u32>,
    indices: Vec<u32>,
    vertices: Vec<u32>,
    texels: Vec<u32>,
}

fn invalid(message: String) -> GpuError {
    GpuError::InvalidScene(message)
}

impl SceneWords {
    fn new(scene: &Scene) -> Result<SceneWords, GpuError> {
        let mesh = &scene.mesh;
        let bvh = &scene.bvh;
        let vertex_count = mesh.positions_mm.len();
        for (field, len) in [
            ("normals", mesh.normals.len()),
            ("branch_ids", mesh.branch_ids.len()),
            ("surface_coords", mesh.surface_coords.len()),
        ] {
            if len != vertex_count {
                return Err(invalid(format!(
                    "mesh field `{field}` has {len} entries: must have one per vertex ({vertex_count})"
                )));
            }
        }
        if bvh.nodes.is_empty() || bvh.triangles.is_empty() {
            return Err(invalid(
                "the BVH is empty: the mesh needs at least one triangle".into(),
            ));
        }
        if bvh.depth > crate::raycast::MAX_DEPTH {
            return Err(invalid(format!(
                "the BVH is {} levels deep: the traversal stack holds {}",
                bvh.depth,
                crate::raycast::MAX_DEPTH + 1
            )));
        }

        let mut nodes = Vec::with_capacity(bvh.nodes.len() * NODE_WORDS);
        for (i, node) in bvh.nodes.iter().enumerate() {
            let children_ok = if node.count == 0 {
                (node.left_or_first as usize) + 1 < bvh.nodes.len()
            } else {
                (node.left_or_first as usize) + (node.count as usize) <= bvh.triangles.len()
            };
            if !children_ok {
                return Err(invalid(format!(
                    "BVH node {i} points past the node or triangle array"
                )));
            }
            nodes.extend(node.min.map(f32::to_bits));
            nodes.push(node.left_or_first);
            nodes.extend(node.max.map(f32::to_bits));
            nodes.push(node.count);
        }

        let mut triangles = Vec::with_capacity(bvh.triangles.len() * TRIANGLE_WORDS);
        for (slot, tri) in bvh.triangles.iter().enumerate() {
            if tri.triangle as usize >= mesh.triangles.len() {
                return Err(invalid(format!(
                    "BVH triangle {slot} refers to mesh triangle {}: the mesh has {}",
                    tri.triangle,
                    mesh.triangles.len()
                )));
            }
            triangles.extend(tri.v0.map(f32::to_bits));
            triangles.push(tri.triangle);
            triangles.extend(tri.v1.map(f32::to_bits));
            triangles.push(tri.pad1);
            triangles.extend(tri.v2.map(f32::to_bits));
            triangles.push(tri.pad2);
        }

        let mut indices = Vec::with_capacity(mesh.triangles.len() * 3);
        for (t, corners) in mesh.triangles.iter().enumerate() {
            if let Some(&index) = corners.iter().find(|&&i| i as usize >= vertex_count) {
                return Err(invalid(format!(
                    "mesh triangle {t} uses vertex {index}: allowed 0..{vertex_count}"
                )));
            }
            indices.extend(corners);
        }

        let mut vertices = Vec::with_capacity(vertex_count * VERTEX_WORDS);
        for v in 0..vertex_count {
            let branch = mesh.branch_ids[v];
            vertices.extend(mesh.normals[v].to_array().map(f32::to_bits));
            vertices.push(branch);
            vertices.extend(mesh.surface_coords[v].map(f32::to_bits));
            vertices.push(scene.cartilage(branch).to_bits());
            vertices.push(0);
        }

        let texture = &scene.texture;
        let texel_count = texture.along_texels as usize * texture.around_texels as usize;
        if texel_count == 0 || texture.texels.len() != texel_count {
            return Err(invalid(format!(
                "mucosa texture is {}×{} texels but stores {}",
                texture.along_texels,
                texture.around_texels,
                texture.texels.len()
            )));
        }
        if texture.along_texels > i32::MAX as u32 || texture.around_texels > i32::MAX as u32 {
            return Err(invalid("mucosa texture is wider than 2³¹ texels".into()));
        }
        let texels = texture
            .texels
            .iter()
            .flat_map(|t| t.map(f32::to_bits))
            .collect();
        Ok(SceneWords {
            nodes,
            triangles,
            indices,
            vertices,
            texels,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::raycast::shapes::closed_cylinder;
    use crate::render::MucosaTexture;

    fn scene() -> Scene {
        Scene::new(
            closed_cylinder(5.0, 30.0, 16, 8, 3),
            Appearance::default(),
            MucosaTexture::flat(),
        )
        .expect("valid scene")
    }

    #[test]
    fn words_follow_the_shader_layout() {
        let scene = scene();
        let words = SceneWords::new(&scene).expect("valid");
        assert_eq!(words.nodes.len(), scene.bvh.nodes.len() * NODE_WORDS);
        assert_eq!(
            words.triangles.len(),
            scene.bvh.triangles.len() * TRIANGLE_WORDS
        );
        assert_eq!(
            words.vertices.len(),
            scene.mesh.positions_mm.len() * VERTEX_WORDS
        );
        // Node 0: min, left_or_first, max, count.
        let root = scene.bvh.nodes[0];
        assert_eq!(f32::from_bits(words.nodes[0]), root.min[0]);
        assert_eq!(words.nodes[3], root.left_or_first);
        assert_eq!(f32::from_bits(words.nodes[6]), root.max[2]);
        assert_eq!(words.nodes[7], root.count);
        // Triangle slot 5: corners, each followed by the source index or padding.
        let tri = scene.bvh.triangles[5];
        let w = &words.triangles[5 * TRIANGLE_WORDS..6 * TRIANGLE_WORDS];
        assert_eq!(f32::from_bits(w[4]), tri.v1[0]);
        assert_eq!(f32::from_bits(w[10]), tri.v2[2]);
        assert_eq!([w[3], w[7], w[11]], [tri.triangle, 0, 0]);
        // Its source triangle's vertex indices, three per triangle.
        let k = 3 * tri.triangle as usize;
        assert_eq!(
            words.indices[k..k + 3],
            scene.mesh.triangles[tri.triangle as usize]
        );
        // Vertex 2: its branch id in word 3, its surface coords in words 4–5.
        let v = &words.vertices[2 * VERTEX_WORDS..3 * VERTEX_WORDS];
        assert_eq!(v[3], scene.mesh.branch_ids[2]);
        assert_eq!(f32::from_bits(v[5]), scene.mesh.surface_coords[2][1]);
    }

    #[test]
    fn inconsistent_scenes_are_rejected() {
        let mut bad = scene();
        bad.mesh.normals.pop();
        let err = SceneWords::new(&bad).err().expect("rejected");
        assert!(err.to_string().contains("normals"), "{err}");

        let mut bad = scene();
        bad.bvh.triangles[0].triangle = u32::MAX;
        assert!(SceneWords::new(&bad).is_err());

        let mut bad = scene();
        bad.mesh.triangles[1][2] = 1_000_000;
        let err = SceneWords::new(&bad).err().expect("rejected");
        assert!(err.to_string().contains("vertex 1000000"), "{err}");

        let mut bad = scene();
        bad.texture.texels.clear();
        let err = SceneWords::new(&bad).err().expect("rejected");
        assert!(err.to_string().contains("texture"), "{err}");
    }
}
