//! Motion blur: sub-frame accumulation in linear light, and the blur length the poses imply.

use std::sync::OnceLock;

use glam::Vec2;

use crate::camera::Camera;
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
    let w = camera.width as usize;
    let h = camera.height as usize;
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
            let Some(ray) = lens.unproject(uv) else {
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
