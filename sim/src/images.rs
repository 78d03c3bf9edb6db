//! Frame channels as files that the field's tools open: 8-bit sRGB PNG, 16-bit PNG branch ids,
//! and OpenEXR float images (depth as one `Z` channel in millimetres; camera-frame normals as
//! `R`, `G`, `B` = x, y, z so that any EXR viewer shows them).
//!
//! EXR files are written uncompressed. Depth and normals are f32 samples with a full mantissa,
//! which deflate does not shrink: ZIP saved 3.6 % of the bytes on the quickstart dataset's
//! frames and took ≈ 28 ms of CPU a frame, a sixth of the generator's time (measured in
//! `docs/benchmarks.md`, session 16). Either way the same pixels give the same bytes.

use std::path::Path;

use exr::prelude::{
    AnyChannel, AnyChannels, Encoding, FlatSamples, Image, Layer, LayerAttributes, WritableImage,
};

use crate::render::Frame;

/// Why a frame channel could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ImageError {
    /// The channel was not rendered or its length does not match the frame size.
    #[error("channel `{channel}` has {len} pixels, expected {expected} (was it rendered?)")]
    Channel {
        /// The channel.
        channel: &'static str,
        /// Its length.
        len: usize,
        /// width × height.
        expected: usize,
    },
    /// The file could not be written.
    #[error("cannot write ({source}): {path}")]
    Io {
        /// The underlying error.
        source: std::io::Error,
        /// The file.
        path: String,
    },
    /// PNG encoding into memory failed.
    #[error("cannot encode PNG: {source}")]
    PngEncode {
        /// The underlying error.
        source: image::ImageError,
    },
    /// EXR encoding into memory failed.
    #[error("cannot encode EXR: {source}")]
    ExrEncode {
        /// The underlying error.
        source: exr::error::Error,
    },
    /// An EXR file could not be read.
    #[error("cannot read EXR ({source}): {path}")]
    Exr {
        /// The underlying error.
        source: exr::error::Error,
        /// The file.
        path: String,
    },
}

fn write_file(bytes: &[u8], path: &Path) -> Result<(), ImageError> {
    std::fs::write(path, bytes).map_err(|source| ImageError::Io {
        source,
        path: path.display().to_string(),
    })
}

fn rgb_bytes(frame: &Frame) -> Vec<u8> {
    frame.rgb.iter().flatten().copied().collect()
}

/// Writes the sRGB colour channel as an 8-bit RGB PNG.
pub fn write_rgb_png(frame: &Frame, path: &Path) -> Result<(), ImageError> {
    write_file(
        &encode_rgb_png(&rgb_bytes(frame), frame.width, frame.height)?,
        path,
    )
}

/// Writes branch ids as a 16-bit grayscale PNG; `Frame::NO_BRANCH` (65535) marks no hit.
pub fn write_ids_png(frame: &Frame, path: &Path) -> Result<(), ImageError> {
    let png = encode_gray16_png("branch_ids", &frame.branch_ids, frame.width, frame.height)?;
    write_file(&png, path)
}

/// Writes depth (camera z, millimetres, 0 = no hit) as a one-channel (`Z`) f32 OpenEXR file.
pub fn write_depth_exr(frame: &Frame, path: &Path) -> Result<(), ImageError> {
    write_file(
        &encode_depth_exr(&frame.depth_mm, frame.width, frame.height)?,
        path,
    )
}

/// Writes camera-frame unit normals as f32 OpenEXR channels `R`, `G`, `B` = x, y, z (zero = no
/// hit).
pub fn write_normals_exr(frame: &Frame, path: &Path) -> Result<(), ImageError> {
    let exr = encode_normals_exr(&frame.normals_camera, frame.width, frame.height)?;
    write_file(&exr, path)
}

/// Checks that a channel of `width × height` pixels has `len` samples.
fn check_len(channel: &'static str, len: usize, width: u32, height: u32) -> Result<(), ImageError> {
    let expected = width as usize * height as usize;
    if len == expected && expected > 0 {
        Ok(())
    } else {
        Err(ImageError::Channel {
            channel,
            len,
            expected,
        })
    }
}

fn encode_png(
    bytes: &[u8],
    width: u32,
    height: u32,
    color: image::ExtendedColorType,
) -> Result<Vec<u8>, ImageError> {
    use image::ImageEncoder as _;
    let mut out = Vec::with_capacity(bytes.len() / 2 + 1024);
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(bytes, width, height, color)
        .map_err(|source| ImageError::PngEncode { source })?;
    Ok(out)
}

/// Encodes interleaved 8-bit sRGB (`width · height · 3` bytes) as an RGB PNG in memory, so a
/// dataset writer can hash it and write it atomically.
pub fn encode_rgb_png(rgb: &[u8], width: u32, height: u32) -> Result<Vec<u8>, ImageError> {
    check_len("rgb", rgb.len() / 3, width, height)?;
    if !rgb.len().is_multiple_of(3) {
        return Err(ImageError::Channel {
            channel: "rgb",
            len: rgb.len(),
            expected: width as usize * height as usize * 3,
        });
    }
    encode_png(rgb, width, height, image::ExtendedColorType::Rgb8)
}

/// Encodes 16-bit samples (branch ids, artifact masks) as a 16-bit grayscale PNG in memory.
pub fn encode_gray16_png(
    channel: &'static str,
    samples: &[u16],
    width: u32,
    height: u32,
) -> Result<Vec<u8>, ImageError> {
    check_len(channel, samples.len(), width, height)?;
    // The encoder takes 16-bit samples as native-endian bytes (the PNG itself is big-endian).
    let bytes: Vec<u8> = samples.iter().flat_map(|s| s.to_ne_bytes()).collect();
    encode_png(&bytes, width, height, image::ExtendedColorType::L16)
}

fn encode_exr(
    width: u32,
    height: u32,
    layer_name: &str,
    channels: Vec<(&str, Vec<f32>)>,
) -> Result<Vec<u8>, ImageError> {
    let list = channels
        .into_iter()
        .map(|(name, samples)| AnyChannel::new(name, FlatSamples::F32(samples)))
        .collect();
    let layer = Layer::new(
        (width as usize, height as usize),
        LayerAttributes::named(layer_name),
        Encoding::UNCOMPRESSED,
        AnyChannels::sort(list),
    );
    let mut out = std::io::Cursor::new(Vec::new());
    // `non_parallel`: otherwise every file spawns its own thread pool, and the callers already
    // encode frames in parallel.
    Image::from_layer(layer)
        .write()
        .non_parallel()
        .to_buffered(&mut out)
        .map_err(|source| ImageError::ExrEncode { source })?;
    Ok(out.into_inner())
}

/// Encodes depth (camera z, mm, 0 = no hit) as a one-channel (`Z`) f32 OpenEXR file in memory.
pub fn encode_depth_exr(depth_mm: &[f32], width: u32, height: u32) -> Result<Vec<u8>, ImageError> {
    check_len("depth_mm", depth_mm.len(), width, height)?;
    encode_exr(width, height, "depth_mm", vec![("Z", depth_mm.to_vec())])
}

/// Encodes depth as a 16-bit PNG in units of 0.01 mm (0 = no surface, saturating at 655.35 mm),
/// for tools without an EXR reader.
pub fn encode_depth_png16(
    depth_mm: &[f32],
    width: u32,
    height: u32,
) -> Result<Vec<u8>, ImageError> {
    let centi: Vec<u16> = depth_mm
        .iter()
        .map(|&d| {
            if d.is_finite() && d > 0.0 {
                (f64::from(d) * 100.0).round().clamp(1.0, 65535.0) as u16
            } else {
                0
            }
        })
        .collect();
    encode_gray16_png("depth_mm", &centi, width, height)
}

/// Encodes camera-frame unit normals as f32 OpenEXR channels `R`, `G`, `B` = x, y, z in memory.
pub fn encode_normals_exr(
    normals_camera: &[[f32; 3]],
    width: u32,
    height: u32,
) -> Result<Vec<u8>, ImageError> {
    check_len("normals_camera", normals_camera.len(), width, height)?;
    let axis = |k: usize| normals_camera.iter().map(|n| n[k]).collect();
    encode_exr(
        width,
        height,
        "normals_camera",
        vec![("R", axis(0)), ("G", axis(1)), ("B", axis(2))],
    )
}

/// Encodes camera-frame normals as an 8-bit RGB PNG of `(n + 1) / 2` (zero normals, no hit,
/// become black).
pub fn encode_normals_png(
    normals_camera: &[[f32; 3]],
    width: u32,
    height: u32,
) -> Result<Vec<u8>, ImageError> {
    check_len("normals_camera", normals_camera.len(), width, height)?;
    let bytes: Vec<u8> = normals_camera
        .iter()
        .flat_map(|n| {
            let hit = n.iter().any(|c| *c != 0.0);
            n.map(|c| {
                if hit {
                    ((c.clamp(-1.0, 1.0) + 1.0) * 0.5 * 255.0).round() as u8
                } else {
                    0
                }
            })
        })
        .collect();
    encode_png(&bytes, width, height, image::ExtendedColorType::Rgb8)
}

/// Reads a one-channel `Z` depth EXR back (for tests and loaders): `(width, height, depth_mm)`.
pub fn read_depth_exr(path: &Path) -> Result<(u32, u32, Vec<f32>), ImageError> {
    use exr::prelude::{ReadChannels as _, ReadLayers as _};
    let exr_err = |source| ImageError::Exr {
        source,
        path: path.display().to_string(),
    };
    let image = exr::prelude::read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .from_file(path)
        .map_err(exr_err)?;
    let layer = image.layer_data;
    let size = layer.size;
    let channel = layer
        .channel_data
        .list
        .iter()
        .find(|c| c.name.to_string() == "Z")
        .ok_or_else(|| exr_err(exr::error::Error::Invalid("no `Z` channel".into())))?;
    let depth = match &channel.sample_data {
        FlatSamples::F32(v) => v.clone(),
        _ => return Err(exr_err(exr::error::Error::Invalid("`Z` is not f32".into()))),
    };
    Ok((size.0 as u32, size.1 as u32, depth))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_round_trips_and_pngs_decode() {
        let frame = Frame {
            width: 3,
            height: 2,
            rgb: vec![[1, 2, 3]; 6],
            depth_mm: vec![0.0, 1.5, 2.25, 100.0, 7.0, 0.125],
            normals_camera: vec![[0.0, 0.0, -1.0]; 6],
            branch_ids: vec![0, 1, 2, 300, Frame::NO_BRANCH, 5],
        };
        let dir = tempfile::tempdir().expect("tempdir");
        let depth = dir.path().join("depth.exr");
        write_depth_exr(&frame, &depth).expect("write depth");
        let (w, h, back) = read_depth_exr(&depth).expect("read depth");
        assert_eq!((w, h), (3, 2));
        assert_eq!(back, frame.depth_mm);
        write_normals_exr(&frame, &dir.path().join("n.exr")).expect("normals");
        let ids = dir.path().join("ids.png");
        write_ids_png(&frame, &ids).expect("ids");
        let img = image::open(&ids).expect("decode").into_luma16();
        assert_eq!(img.as_raw(), &frame.branch_ids);
        let rgb = dir.path().join("rgb.png");
        write_rgb_png(&frame, &rgb).expect("rgb");
        assert_eq!(
            image::open(&rgb).expect("decode").into_rgb8().as_raw()[..3],
            [1, 2, 3]
        );
        let empty = Frame {
            width: 3,
            height: 2,
            ..Frame::default()
        };
        assert!(write_rgb_png(&empty, &rgb).is_err());
    }
}
