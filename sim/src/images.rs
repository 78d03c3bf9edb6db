//! Frame channels as files that the field's tools open: 8-bit sRGB PNG, 16-bit PNG branch ids,
//! and OpenEXR float images (depth as one `Z` channel in millimetres; camera-frame normals as
//! `R`, `G`, `B` = x, y, z so that any EXR viewer shows them).
//!
//! EXR files use ZIP compression, which is lossless and gives the same bytes for the same
//! pixels on every run.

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
    /// PNG encoding or the file system failed.
    #[error("cannot write PNG ({source}): {path}")]
    Png {
        /// The underlying error.
        source: image::ImageError,
        /// The file.
        path: String,
    },
    /// EXR encoding or the file system failed.
    #[error("cannot write EXR ({source}): {path}")]
    Exr {
        /// The underlying error.
        source: exr::error::Error,
        /// The file.
        path: String,
    },
}

fn check(channel: &'static str, len: usize, frame: &Frame) -> Result<(), ImageError> {
    let expected = frame.width as usize * frame.height as usize;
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

fn save_png(
    bytes: &[u8],
    frame: &Frame,
    color: image::ExtendedColorType,
    path: &Path,
) -> Result<(), ImageError> {
    image::save_buffer(path, bytes, frame.width, frame.height, color).map_err(|source| {
        ImageError::Png {
            source,
            path: path.display().to_string(),
        }
    })
}

/// Writes the sRGB colour channel as an 8-bit RGB PNG.
pub fn write_rgb_png(frame: &Frame, path: &Path) -> Result<(), ImageError> {
    check("rgb", frame.rgb.len(), frame)?;
    let bytes: Vec<u8> = frame.rgb.iter().flatten().copied().collect();
    save_png(&bytes, frame, image::ExtendedColorType::Rgb8, path)
}

/// Writes branch ids as a 16-bit grayscale PNG; `Frame::NO_BRANCH` (65535) marks no hit.
pub fn write_ids_png(frame: &Frame, path: &Path) -> Result<(), ImageError> {
    check("branch_ids", frame.branch_ids.len(), frame)?;
    // `save_buffer` takes 16-bit samples as native-endian bytes (the PNG itself is big-endian).
    let bytes: Vec<u8> = frame
        .branch_ids
        .iter()
        .flat_map(|id| id.to_ne_bytes())
        .collect();
    save_png(&bytes, frame, image::ExtendedColorType::L16, path)
}

fn write_exr(
    width: u32,
    height: u32,
    layer_name: &str,
    channels: Vec<(&str, Vec<f32>)>,
    path: &Path,
) -> Result<(), ImageError> {
    let list = channels
        .into_iter()
        .map(|(name, samples)| AnyChannel::new(name, FlatSamples::F32(samples)))
        .collect();
    let layer = Layer::new(
        (width as usize, height as usize),
        LayerAttributes::named(layer_name),
        Encoding::SMALL_LOSSLESS,
        AnyChannels::sort(list),
    );
    Image::from_layer(layer)
        .write()
        .to_file(path)
        .map_err(|source| ImageError::Exr {
            source,
            path: path.display().to_string(),
        })
}

/// Writes depth (camera z, millimetres, 0 = no hit) as a one-channel (`Z`) f32 OpenEXR file.
pub fn write_depth_exr(frame: &Frame, path: &Path) -> Result<(), ImageError> {
    check("depth_mm", frame.depth_mm.len(), frame)?;
    write_exr(
        frame.width,
        frame.height,
        "depth_mm",
        vec![("Z", frame.depth_mm.clone())],
        path,
    )
}

/// Writes camera-frame unit normals as f32 OpenEXR channels `R`, `G`, `B` = x, y, z (zero = no
/// hit).
pub fn write_normals_exr(frame: &Frame, path: &Path) -> Result<(), ImageError> {
    check("normals_camera", frame.normals_camera.len(), frame)?;
    let axis = |k: usize| frame.normals_camera.iter().map(|n| n[k]).collect();
    write_exr(
        frame.width,
        frame.height,
        "normals_camera",
        vec![("R", axis(0)), ("G", axis(1)), ("B", axis(2))],
        path,
    )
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
