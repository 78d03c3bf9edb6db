//! Motion blur: sub-frame accumulation in linear light, and the blur length the poses imply.

use std::sync::OnceLock;

use glam::{Affine3A, Vec2, Vec3, Vec4};
use rayon::prelude::*;

use crate::camera::{Camera, Lens, RayTable};
use crate::pose::Pose;

/// sRGB byte → linear light, the IEC 61966-2-1 decoding, tabulated once.
pub(crate) fn srgb_to_linear_lut() -> &'static [f32; 256] {
    static LUT: OnceLock<[f32; 256]> = OnceLock::new();
    LUT.get_or_init(|| {
        let mut lut = [0.0f32; 256];
        for (b, out) in lut.iter_mut().enumerate() {
            let x = b as f32 / 255.0;
            *out = if x <= 0.040_45 {
                x / 12.92
            } else {
                ((x + 0.055) / 1.055).powf(2.4)
            };
        }
        lut
    })
}

/// Linear light → sRGB byte (clamped, round to nearest), the renderer's encoding.
pub(crate) use crate::render::linear_to_srgb8 as encode;

/// Averages sub-frame RGB renders (in linear light) into the blurred frame; all same size.
///
/// Each sub-frame is 8-bit sRGB, `width × height × 3` bytes row-major. A sub-frame that is
/// shorter than that counts only where it has bytes; no sub-frames give a black frame. The sum
/// runs in sub-frame order, so the result does not depend on threads.
pub fn accumulate_subframes(subframes_rgb: &[&[u8]], width: u32, height: u32) -> Vec<u8> {
    let n = width as usize * height as usize * 3;
    let lut = srgb_to_linear_lut();
    (0..n)
        .map(|i| {
            let mut sum = 0.0f32;
            let mut count = 0u32;
            for sub in subframes_rgb {
                if let Some(&b) = sub.get(i) {
                    sum += lut[b as usize];
                    count += 1;
                }
            }
            if count == 0 {
                0
            } else {
                encode(sum / count as f32)
            }
        })
        .collect()
}

/// Projected motion of the scene during the shutter, pixels: the median, over pixels with
/// depth, of the image displacement of their 3D points between the first (`pose_open`) and
/// last (`pose_close`) sub-frame pose.
///
/// `depth_mm` is the z-depth (camera frame, 0 = no hit) seen from `pose_open`, `width × height`
/// of `camera`. Pixels whose point leaves the lens's valid region at `pose_close` do not count.
/// For speed the median is taken over a regular grid of at most about 128 × 128 pixels. Returns
/// 0 when no pixel counts.
pub fn blur_length_px(
    camera: &Camera,
    depth_mm: &[f32],
    pose_open: &Pose,
    pose_close: &Pose,
) -> f32 {
    let lens = camera.lens();
    median_motion_px(
        &lens,
        camera.width,
        camera.height,
        |uv| lens.unproject(uv),
        depth_mm,
        pose_open,
        pose_close,
    )
}

/// [`blur_length_px`] with the camera's rays already unprojected (what the generator holds):
/// the same value, without an iterative unprojection per sampled pixel.
pub fn blur_length_px_from_rays(
    lens: &Lens,
    rays: &RayTable,
    depth_mm: &[f32],
    pose_open: &Pose,
    pose_close: &Pose,
) -> f32 {
    median_motion_px(
        lens,
        rays.width,
        rays.height,
        |uv| rays.ray(uv.x as u32, uv.y as u32),
        depth_mm,
        pose_open,
        pose_close,
    )
}

/// The median image motion of [`blur_length_px`], with `ray_at(pixel)` the unit camera ray.
fn median_motion_px(
    lens: &Lens,
    width: u32,
    height: u32,
    ray_at: impl Fn(Vec2) -> Option<Vec3>,
    depth_mm: &[f32],
    pose_open: &Pose,
    pose_close: &Pose,
) -> f32 {
    let w = width as usize;
    let h = height as usize;
    if depth_mm.len() < w * h {
        return 0.0;
    }
    let stride = w.max(h).div_ceil(128).max(1);
    // camera_close_from_camera_open = (world_from_close)^-1 * world_from_open.
    let close_from_open = pose_close.inverse().compose(pose_open);
    let mut lengths = Vec::new();
    for v in (0..h).step_by(stride) {
        for u in (0..w).step_by(stride) {
            let d = depth_mm[v * w + u];
            if !(d.is_finite() && d > 0.0) {
                continue;
            }
            let uv = Vec2::new(u as f32, v as f32);
            let Some(ray) = ray_at(uv) else {
                continue;
            };
            let p_open = ray * (d / ray.z);
            let p_close = close_from_open.transform_point(p_open);
            if let Some(uv_close) = lens.project(p_close) {
                lengths.push((uv_close - uv).length());
            }
        }
    }
    if lengths.is_empty() {
        return 0.0;
    }
    lengths.sort_by(f32::total_cmp);
    let mid = lengths.len() / 2;
    if lengths.len() % 2 == 1 {
        lengths[mid]
    } else {
        0.5 * (lengths[mid - 1] + lengths[mid])
    }
}

/// Fixed-point steps of the backward warp in [`warp_exposure`] after its start at `q − flow(q)`.
/// One step is what the flow's variation across a pixel's neighbourhood needs; more oscillate at
/// depth edges. Against rendered sub-frames on quickstart's frames, mean |Δ| over the frames was
/// 0.308, 0.300, 0.304, 0.301 /255 for 0 to 3 steps, and 0.604, 0.496, 0.583, 0.497 with a 4×
/// longer shutter (the `warp_check` comparison in `docs/benchmarks.md`, session 21, measured
/// before pixels without a hit lost their weight).
const WARP_STEPS: usize = 1;

/// Motion blur without re-rendering: every sub-frame is the clean frame warped through its own
/// depth to the sub-frame pose, and the sub-frames are averaged in linear light in order.
///
/// Pixel `p` of the clean frame (at `world_from_camera`) sees the point `ray(p) · depth / z`; at
/// sub-frame pose `k` that point lands at `p + flow_k(p)`. Sub-frame `k`'s pixel `q` takes the
/// clean colour (bilinear, linear light) at the `p` with `p + flow_k(p) = q`, found by the
/// fixed-point steps `p ← q − flow_k(p)` with `flow_k` interpolated bilinearly. Only pixels
/// that hit the wall move: the others (outside the lens's image circle, at its rim where the
/// near plane cuts the rays, lumens beyond the far plane) keep their clean bytes and carry no
/// weight in either interpolation, nor do points that leave the lens's valid region, so no edge
/// is darkened by the black beside it. A sub-frame pose equal to the frame's is the clean frame
/// itself. What a re-render would add and this does not: parallax fill at depth edges (the warp
/// stretches the nearer side over what it uncovers), the shading of a light that moves with the
/// tip (highlights included), and the vignetting, which stays with the sensor.
///
/// `rays` and `clean_rgb`/`depth_mm` are `width × height` of the same camera as `lens`; the
/// result is `width × height × 3` sRGB bytes (the clean bytes when there are no sub-frames or
/// the buffers are shorter than that). Rows are independent, so the result does not depend on
/// threads.
pub fn warp_exposure(
    lens: &Lens,
    rays: &RayTable,
    clean_rgb: &[[u8; 3]],
    depth_mm: &[f32],
    world_from_camera: &Pose,
    subposes: &[Pose],
) -> Vec<u8> {
    let w = rays.width as usize;
    let h = rays.height as usize;
    let n = w * h;
    if subposes.is_empty() || clean_rgb.len() < n || depth_mm.len() < n || w == 0 || h == 0 {
        return clean_rgb.iter().flatten().copied().collect();
    }
    let lut = srgb_to_linear_lut();
    // Where the clean frame hit the wall: ray valid and depth positive. Only these pixels move
    // and lend their colour; the others (outside the lens's image circle, rays the near plane
    // cuts at the circle's rim, lumens beyond the far plane) stay as they are, as they do in a
    // render at a pose a fraction of a millimetre away.
    let hit =
        |i: usize| rays.dirs_camera[i].z > 0.0 && depth_mm[i].is_finite() && depth_mm[i] > 0.0;
    // Linear colour with a weight, 1 where the frame hit and 0 elsewhere, so that a sample next
    // to what saw nothing takes only the pixels that saw the wall.
    let linear: Vec<Vec4> = (0..n)
        .map(|i| {
            if hit(i) {
                Vec3::from_array(clean_rgb[i].map(|b| lut[b as usize])).extend(1.0)
            } else {
                Vec4::ZERO
            }
        })
        .collect();
    // The clean frame's points, camera frame, mm (zero where it hit nothing).
    let points: Vec<Vec3> = (0..n)
        .map(|i| {
            let dir = rays.dirs_camera[i];
            if hit(i) {
                dir * (depth_mm[i] / dir.z)
            } else {
                Vec3::ZERO
            }
        })
        .collect();
    // Each sub-frame's flow field, pixels, weighted as the colour is (0 also where the point
    // leaves the lens's valid region); `None` for the frame's own pose.
    let flows: Vec<Option<Vec<Vec4>>> = subposes
        .iter()
        .map(|sub| {
            (sub != world_from_camera).then(|| {
                let sub_from_clean = sub.inverse().compose(world_from_camera);
                // As a matrix: a quarter of the quaternion rotation's arithmetic per point.
                let sub_from_clean = Affine3A::from_rotation_translation(
                    sub_from_clean.rotation,
                    sub_from_clean.translation_mm,
                );
                let mut flow = vec![Vec4::ZERO; n];
                flow.par_chunks_mut(w).enumerate().for_each(|(v, row)| {
                    for (u, f) in row.iter_mut().enumerate() {
                        let p = points[v * w + u];
                        if linear[v * w + u].w > 0.0
                            && let Some(q) = lens.project(sub_from_clean.transform_point3(p))
                        {
                            let d = q - Vec2::new(u as f32, v as f32);
                            *f = Vec4::new(d.x, d.y, 1.0, 0.0);
                        }
                    }
                });
                flow
            })
        })
        .collect();
    let count = subposes.len() as f32;
    let mut out = vec![0u8; 3 * n];
    out.par_chunks_mut(3 * w).enumerate().for_each(|(v, row)| {
        for (u, px) in row.chunks_exact_mut(3).enumerate() {
            let i = v * w + u;
            if linear[i].w == 0.0 {
                px.copy_from_slice(&clean_rgb[i]);
                continue;
            }
            let q = Vec2::new(u as f32, v as f32);
            let mut sum = Vec3::ZERO;
            for flow in &flows {
                sum += match flow {
                    None => linear[i].truncate(),
                    Some(flow) => {
                        let mut p = q - flow[i].truncate().truncate();
                        for _ in 0..WARP_STEPS {
                            let f = bilinear(flow, w, h, p);
                            // No seeing pixel around: keep the step's start.
                            if f.z > 0.0 {
                                p = q - f.truncate().truncate() / f.z;
                            }
                        }
                        let c = bilinear(&linear, w, h, p);
                        if c.w > 0.0 {
                            c.truncate() / c.w
                        } else {
                            linear[i].truncate()
                        }
                    }
                };
            }
            let mean = sum / count;
            px[0] = encode(mean.x);
            px[1] = encode(mean.y);
            px[2] = encode(mean.z);
        }
    });
    out
}

/// A bilinear sample of a `w × h` row-major field at pixel coordinates `p` (pixel centres at
/// integers), clamped to the edge pixels.
#[inline]
fn bilinear<T>(field: &[T], w: usize, h: usize, p: Vec2) -> T
where
    T: Copy + std::ops::Mul<f32, Output = T> + std::ops::Add<Output = T>,
{
    let x = p.x.clamp(0.0, (w - 1) as f32);
    let y = p.y.clamp(0.0, (h - 1) as f32);
    // Non-negative after the clamp, so truncation is the floor (and no libm call).
    let (x0, y0) = (x as usize, y as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let at = |xx: usize, yy: usize| field[yy * w + xx];
    let top = at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx;
    let bottom = at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx;
    top * (1.0 - fy) + bottom * fy
}
