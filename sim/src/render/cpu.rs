//! The CPU reference renderer and the tracker's depth fast path.
//!
//! Both find each pixel's closest hit with the BVH and the watertight ray/triangle test. A frame
//! of 80×80 pixels or more (`PRIMARY_MIN_PIXELS`) walks the tree once for all its rays
//! ([`Bvh::primary_hits`](crate::raycast::Bvh::primary_hits)); smaller frames cast 4×4 packets,
//! and the tracker's fast path ([`DepthRenderer`], one thread, any size) walks the tree once with
//! lists of rays ([`Bvh::intersect_batch`](crate::raycast::Bvh::intersect_batch)). All three give
//! the same hits bit for bit.

use glam::{Mat3, Vec3};
use rayon::prelude::*;

use super::shading::{cartilage_ring, encode_srgb8, mucosa_albedo, vignetting, wet_mucosa};
use super::{Channels, Frame, RenderError, Scene};
use crate::camera::{Camera, RayTable};
use crate::pose::Pose;
use crate::raycast::{Hit, PACKET_SIZE, PrimaryGrid, PrimaryView, RayBatch};

/// Pixel rows per parallel work item, and the side of the square ray packets within them
/// (4×4 measured faster than 2×2 and no slower than 8×8 on the adult airway at 256×256).
const TILE: usize = 4;
const _: () = assert!(TILE * TILE == PACKET_SIZE);

/// Smallest frame (in pixels) that [`CpuRenderer`] renders by rasterised primary visibility
/// (`Bvh::primary_hits`); smaller ones cast packets. CPU ms per frame on one thread, trachea poses,
/// `RENDER_AB=<side>` in `sim/benches/render.rs`, packets against rasterised: 64×64 3.13 / 3.29,
/// 96×96 5.21 / 4.53, 128×128 8.25 / 5.81.
const PRIMARY_MIN_PIXELS: usize = 80 * 80;

/// The frame-wide part of a ray cast for `camera` at `pose`: where the eye is and its clip
/// range.
fn eye_at(camera: &Camera, pose: &Pose) -> PrimaryView {
    PrimaryView {
        origin_mm: pose.translation_mm,
        world_from_camera: Mat3::from_quat(pose.rotation),
        near_mm: camera.near_mm as f32,
        far_mm: camera.far_mm as f32,
    }
}

/// Casts a block of whole image rows (at most [`TILE`] of them, `width` pixels each) in
/// `TILE`×`TILE` packets and hands every pixel's result to `emit(index in block, result)`.
/// Each pixel's result equals a single-ray [`PrimaryView::cast`] (the packet traversal finds the
/// same hits, ties included).
fn cast_block(
    eye: &PrimaryView,
    scene: &Scene,
    dirs_camera: &[Vec3],
    width: usize,
    mut emit: impl FnMut(usize, Option<Hit>),
) {
    let rows = dirs_camera.len() / width.max(1);
    for tile_x in (0..width).step_by(TILE) {
        let mut index = [0usize; PACKET_SIZE];
        let mut dir_world = [Vec3::ZERO; PACKET_SIZE];
        let mut t_min = [0f32; PACKET_SIZE];
        let mut t_max = [0f32; PACKET_SIZE];
        let mut count = 0;
        for r in 0..rows {
            for c in tile_x..(tile_x + TILE).min(width) {
                let i = r * width + c;
                let d = dirs_camera[i];
                if d.z.is_nan() || d.z <= 0.0 {
                    emit(i, None);
                    continue;
                }
                let inv_z = 1.0 / d.z;
                index[count] = i;
                dir_world[count] = eye.world_from_camera * d;
                t_min[count] = eye.near_mm * inv_z;
                t_max[count] = eye.far_mm * inv_z;
                count += 1;
            }
        }
        let mut hits = [None; PACKET_SIZE];
        scene.bvh.intersect_packet(
            eye.origin_mm,
            &dir_world[..count],
            &t_min[..count],
            &t_max[..count],
            &mut hits[..count],
        );
        for j in 0..count {
            emit(index[j], hits[j]);
        }
    }
}

/// Barycentric weights `[1 − u − v, u, v]` of a hit.
#[inline]
fn weights(hit: &Hit) -> [f32; 3] {
    [1.0 - hit.u - hit.v, hit.u, hit.v]
}

/// The branch of the hit triangle's corner with the largest weight (first corner on ties).
#[inline]
fn hit_branch(scene: &Scene, hit: &Hit) -> u16 {
    let Some(tri) = scene.mesh.triangles.get(hit.triangle as usize) else {
        return Frame::NO_BRANCH;
    };
    let w = weights(hit);
    let mut k = 0;
    if w[1] > w[k] {
        k = 1;
    }
    if w[2] > w[k] {
        k = 2;
    }
    scene
        .mesh
        .branch_ids
        .get(tri[k] as usize)
        .map_or(Frame::NO_BRANCH, |&b| b as u16)
}

/// The interpolated outward (into the wall) unit normal at a hit, world frame; falls back to the
/// face normal where the corner normals cancel.
#[inline]
fn hit_normal_world(scene: &Scene, hit: &Hit) -> Vec3 {
    let Some(&[a, b, c]) = scene.mesh.triangles.get(hit.triangle as usize) else {
        return Vec3::ZERO;
    };
    let (a, b, c) = (a as usize, b as usize, c as usize);
    let w = weights(hit);
    let n = &scene.mesh.normals;
    let interpolated = n[a] * w[0] + n[b] * w[1] + n[c] * w[2];
    interpolated.try_normalize().unwrap_or_else(|| {
        let p = &scene.mesh.positions_mm;
        (p[b] - p[a]).cross(p[c] - p[a]).normalize_or_zero()
    })
}

/// Interpolated `[along_mm, around_rad]`; `around` is unwrapped relative to the first corner so a
/// triangle across the 2π seam interpolates the short way.
#[inline]
fn hit_surface_coords(scene: &Scene, hit: &Hit) -> [f32; 2] {
    use std::f32::consts::{PI, TAU};
    let Some(&[a, b, c]) = scene.mesh.triangles.get(hit.triangle as usize) else {
        return [0.0, 0.0];
    };
    let sc = &scene.mesh.surface_coords;
    let (sa, sb, sc_) = (sc[a as usize], sc[b as usize], sc[c as usize]);
    let unwrap = |x: f32| {
        let d = x - sa[1];
        if d > PI {
            x - TAU
        } else if d < -PI {
            x + TAU
        } else {
            x
        }
    };
    let w = weights(hit);
    [
        sa[0] * w[0] + sb[0] * w[1] + sc_[0] * w[2],
        sa[1] * w[0] + unwrap(sb[1]) * w[1] + unwrap(sc_[1]) * w[2],
    ]
}

/// The sRGB colour of a hit seen along `dir_world` through the pixel with camera-frame ray
/// `dir_camera`.
fn shade(scene: &Scene, hit: &Hit, dir_camera: Vec3, dir_world: Vec3) -> [u8; 3] {
    let app = &scene.appearance;
    let n_out = hit_normal_world(scene, hit);
    // The lumen-facing normal is −n_out and the view vector is −dir: their cosine is n_out·dir.
    let cos_incidence = n_out.dot(dir_world);
    let [along_mm, around_rad] = hit_surface_coords(scene, hit);
    let branch = hit_branch(scene, hit);
    let (s, t) = scene
        .texture
        .coords(along_mm, around_rad, u32::from(branch));
    let pattern = scene.texture.sample(s, t);
    let ring = cartilage_ring(along_mm, n_out, scene.cartilage(u32::from(branch)), app);
    let albedo = mucosa_albedo(pattern, ring, app);
    let radiance = wet_mucosa(albedo, pattern[3], cos_incidence, hit.t_mm, app);
    let vig = vignetting(dir_camera.z, app);
    encode_srgb8(radiance.map(|r| r * vig), app.exposure)
}

/// The CPU reference renderer for one camera: every channel, parallel over rows with rayon,
/// byte-identical at any thread count (each pixel is a pure function of its ray).
#[derive(Clone, Debug)]
pub struct CpuRenderer {
    camera: Camera,
    rays: RayTable,
    /// Boxed: a dozen buffers, which would make every renderer enum around it large.
    grid: Box<PrimaryGrid>,
}

impl CpuRenderer {
    /// A renderer for `camera` (validated); precomputes its ray table.
    pub fn new(camera: &Camera) -> Result<CpuRenderer, RenderError> {
        camera.validate()?;
        let rays = RayTable::new(camera);
        let grid = Box::new(PrimaryGrid::new(&rays.dirs_camera, camera.width as usize));
        Ok(CpuRenderer {
            camera: camera.clone(),
            rays,
            grid,
        })
    }

    /// The camera.
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// The per-pixel rays.
    pub fn rays(&self) -> &RayTable {
        &self.rays
    }

    /// Renders `scene` from `pose` (`world_from_camera`).
    pub fn render(&self, scene: &Scene, pose: &Pose, channels: Channels) -> Frame {
        let mut frame = Frame::default();
        self.render_into(scene, pose, channels, &mut frame);
        frame
    }

    /// Renders into `frame`, reusing its buffers (resized to the camera; disabled channels are
    /// cleared).
    pub fn render_into(&self, scene: &Scene, pose: &Pose, channels: Channels, frame: &mut Frame) {
        let w = self.camera.width as usize;
        let n = self.camera.pixel_count();
        let eye = eye_at(&self.camera, pose);
        frame.width = self.camera.width;
        frame.height = self.camera.height;
        let dirs = &self.rays.dirs_camera;

        // Every pixel's closest hit: from one rasterising walk of the tree for a large frame, by
        // packets of rays for a small one (the same hits either way, bit for bit).
        let mut hits: Vec<Option<Hit>> = vec![None; n];
        if n >= PRIMARY_MIN_PIXELS {
            scene.bvh.primary_hits(&self.grid, &eye, &mut hits);
        } else {
            hits.par_chunks_mut(w * TILE)
                .zip(dirs.par_chunks(w * TILE))
                .for_each(|(hit_block, dir_block)| {
                    cast_block(&eye, scene, dir_block, w, |i, r| hit_block[i] = r);
                });
        }
        frame.depth_mm.resize(n, 0.0);
        frame
            .depth_mm
            .par_chunks_mut(w)
            .zip(hits.par_chunks(w))
            .zip(dirs.par_chunks(w))
            .for_each(|((depth_row, hit_row), dir_row)| {
                for ((depth, hit), d) in depth_row.iter_mut().zip(hit_row).zip(dir_row) {
                    *depth = hit.map_or(0.0, |h| h.t_mm * d.z);
                }
            });

        if channels.rgb {
            frame.rgb.resize(n, [0; 3]);
            frame
                .rgb
                .par_chunks_mut(w)
                .zip(hits.par_chunks(w))
                .zip(dirs.par_chunks(w))
                .for_each(|((rgb_row, hit_row), dir_row)| {
                    for ((px, slot), &dir) in rgb_row.iter_mut().zip(hit_row).zip(dir_row) {
                        *px = slot.map_or([0; 3], |hit| {
                            shade(scene, &hit, dir, eye.world_from_camera * dir)
                        });
                    }
                });
        } else {
            frame.rgb.clear();
        }

        if channels.normals {
            let camera_from_world = eye.world_from_camera.transpose();
            frame.normals_camera.resize(n, [0.0; 3]);
            frame
                .normals_camera
                .par_chunks_mut(w)
                .zip(hits.par_chunks(w))
                .for_each(|(row, hit_row)| {
                    for (px, slot) in row.iter_mut().zip(hit_row) {
                        *px = slot.map_or([0.0; 3], |hit| {
                            (camera_from_world * -hit_normal_world(scene, &hit)).to_array()
                        });
                    }
                });
        } else {
            frame.normals_camera.clear();
        }

        if channels.branch_ids {
            frame.branch_ids.resize(n, Frame::NO_BRANCH);
            frame
                .branch_ids
                .par_chunks_mut(w)
                .zip(hits.par_chunks(w))
                .for_each(|(row, hit_row)| {
                    for (px, slot) in row.iter_mut().zip(hit_row) {
                        *px = slot.map_or(Frame::NO_BRANCH, |hit| hit_branch(scene, &hit));
                    }
                });
        } else {
            frame.branch_ids.clear();
        }
    }
}

thread_local! {
    /// Each thread's rays for [`DepthRenderer`]: the tracker renders candidate poses on many
    /// threads through one renderer, and a batch reused per thread keeps calls allocation-free.
    static BATCH: std::cell::RefCell<RayBatch> = std::cell::RefCell::new(RayBatch::new());
}

/// The tracker's fast path: depth (and optionally branch ids) for one pose into caller-owned
/// buffers, single-threaded and allocation-free (the tracker parallelises over candidate poses
/// itself; each thread's ray batch grows once, on its first call). Same rays, clipping and
/// conventions as [`CpuRenderer`], so its depth equals the CPU renderer's bit for bit at the
/// same camera.
#[derive(Clone, Debug)]
pub struct DepthRenderer {
    camera: Camera,
    rays: RayTable,
}

impl DepthRenderer {
    /// A fast path for `camera` (validated; typically 32×32, see [`Camera::scaled`]).
    pub fn new(camera: &Camera) -> Result<DepthRenderer, RenderError> {
        camera.validate()?;
        Ok(DepthRenderer {
            camera: camera.clone(),
            rays: RayTable::new(camera),
        })
    }

    /// The camera.
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// Pixels per frame: the length the buffers must have.
    pub fn pixel_count(&self) -> usize {
        self.camera.pixel_count()
    }

    /// Renders depth (mm, 0 = no hit) and, when given, branch ids ([`Frame::NO_BRANCH`] = no
    /// hit), row-major. Fails only when a buffer's length is not [`Self::pixel_count`].
    pub fn render(
        &self,
        scene: &Scene,
        pose: &Pose,
        depth_mm: &mut [f32],
        branch_ids: Option<&mut [u16]>,
    ) -> Result<(), RenderError> {
        let n = self.pixel_count();
        if depth_mm.len() != n {
            return Err(RenderError::BufferSize {
                buffer: "depth_mm",
                len: depth_mm.len(),
                expected: n,
            });
        }
        if let Some(ids) = &branch_ids
            && ids.len() != n
        {
            return Err(RenderError::BufferSize {
                buffer: "branch_ids",
                len: ids.len(),
                expected: n,
            });
        }
        let eye = eye_at(&self.camera, pose);
        let dirs = &self.rays.dirs_camera;
        // The tree is walked once with every ray of the frame (`Bvh::intersect_batch`). At 16×16
        // and 32×32 neighbouring rays are too far apart for a packet to share nodes; from 48×48 to
        // 256×256 the walk measured 2.8–4.4 times faster than 4×4 packets on one thread (0.27
        // against 1.2 ms at 48, 7.0 against 19.4 ms at 256; `docs/benchmarks.md`, session 23).
        // Its lists took about 250 bytes a ray on the adult airway (16 MB a thread at 256×256).
        BATCH.with_borrow_mut(|batch| {
            batch.reset(eye.origin_mm);
            eye.push_rays(batch, dirs);
            scene.bvh.intersect_batch(batch);
            match branch_ids {
                Some(ids) => {
                    for (i, ((depth, id), d)) in depth_mm
                        .iter_mut()
                        .zip(ids.iter_mut())
                        .zip(dirs)
                        .enumerate()
                    {
                        match batch.hit(i) {
                            Some(hit) => {
                                *depth = hit.t_mm * d.z;
                                *id = hit_branch(scene, &hit);
                            }
                            None => {
                                *depth = 0.0;
                                *id = Frame::NO_BRANCH;
                            }
                        }
                    }
                }
                None => {
                    for (i, (depth, d)) in depth_mm.iter_mut().zip(dirs).enumerate() {
                        *depth = batch.hit(i).map_or(0.0, |h| h.t_mm * d.z);
                    }
                }
            }
        });
        Ok(())
    }
}
