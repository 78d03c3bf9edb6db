//! Contact sheets: a grid of a dataset's frames, one row per channel, for a person to look at.

use std::path::Path;

use image::{Rgb, RgbImage};

use super::{DatasetError, frame_file};
use crate::artifacts::ArtifactKind;

/// One colour per artifact class, in mask-bit order (distinct at a glance). Sensor noise and
/// compression touch every pixel of most frames, so they are not drawn (black); motion blur is
/// a dim grey so that the classes that hide the wall stand out.
const MASK_COLOURS: [[u8; 3]; 10] = [
    [80, 170, 255],  // bubbles
    [120, 230, 120], // mucus
    [60, 60, 60],    // motion blur
    [255, 235, 80],  // specular
    [255, 140, 40],  // overexposure
    [90, 90, 200],   // underexposure
    [200, 120, 255], // defocus
    [255, 40, 40],   // red-out
    [0, 0, 0],       // noise
    [0, 0, 0],       // compression
];

/// A perceptually ordered dark-to-bright ramp (inferno-like), for depth: near is bright.
fn ramp(x: f32) -> [u8; 3] {
    const STOPS: [[f32; 3]; 5] = [
        [0.0, 0.0, 4.0],
        [87.0, 16.0, 110.0],
        [188.0, 55.0, 84.0],
        [249.0, 142.0, 9.0],
        [252.0, 255.0, 164.0],
    ];
    let x = x.clamp(0.0, 1.0) * (STOPS.len() - 1) as f32;
    let i = (x.floor() as usize).min(STOPS.len() - 2);
    let f = x - i as f32;
    let mix = |k: usize| (STOPS[i][k] + (STOPS[i + 1][k] - STOPS[i][k]) * f).round() as u8;
    [mix(0), mix(1), mix(2)]
}

fn corrupt(path: &Path, what: String) -> DatasetError {
    DatasetError::Corrupt {
        what,
        path: path.to_path_buf(),
    }
}

fn open_rgb(path: &Path) -> Result<RgbImage, DatasetError> {
    image::open(path)
        .map(|i| i.into_rgb8())
        .map_err(|e| corrupt(path, format!("unreadable image ({e})")))
}

fn depth_tile(dir: &Path, index: usize) -> Result<Option<RgbImage>, DatasetError> {
    let exr = dir.join(frame_file("depth", index, "exr"));
    let png = dir.join(frame_file("depth", index, "png"));
    let (w, h, depth_mm) = if exr.exists() {
        crate::images::read_depth_exr(&exr)
            .map_err(|e| corrupt(&exr, format!("unreadable depth ({e})")))?
    } else if png.exists() {
        let img = image::open(&png)
            .map_err(|e| corrupt(&png, format!("unreadable depth ({e})")))?
            .into_luma16();
        let (w, h) = img.dimensions();
        (
            w,
            h,
            img.pixels().map(|p| f32::from(p.0[0]) / 100.0).collect(),
        )
    } else {
        return Ok(None);
    };
    // Log scale from 1 mm (bright) to 100 mm (dark): bronchoscopic depth spans two decades.
    let mut tile = RgbImage::new(w, h);
    for (px, &d) in tile.pixels_mut().zip(&depth_mm) {
        *px = if d > 0.0 && d.is_finite() {
            Rgb(ramp(1.0 - d.max(1.0).log10() / 2.0))
        } else {
            Rgb([0, 0, 0])
        };
    }
    Ok(Some(tile))
}

fn mask_tile(path: &Path) -> Result<Option<RgbImage>, DatasetError> {
    if !path.exists() {
        return Ok(None);
    }
    let img = image::open(path)
        .map_err(|e| corrupt(path, format!("unreadable mask ({e})")))?
        .into_luma16();
    let (w, h) = img.dimensions();
    let mut tile = RgbImage::new(w, h);
    for (px, m) in tile.pixels_mut().zip(img.pixels()) {
        let bits = m.0[0];
        let mut c = [0_u8; 3];
        for (k, kind) in ArtifactKind::ALL.iter().enumerate() {
            if bits & kind.mask_bit() != 0 {
                for (ch, v) in c.iter_mut().zip(MASK_COLOURS[k]) {
                    *ch = (*ch).max(v);
                }
            }
        }
        *px = Rgb(c);
    }
    Ok(Some(tile))
}

/// A contact sheet of `columns` frames evenly spread over frames `0..frame_count` of the dataset
/// (or patient) folder `dir`: one row each for `rgb/`, `clean/`, `depth/` (log-scaled, near
/// bright) and `masks/` (a colour per artifact class), for the channels the folder has. Frames
/// are separated by a 2-pixel gap.
pub fn contact_sheet(
    dir: &Path,
    frame_count: usize,
    columns: usize,
) -> Result<RgbImage, DatasetError> {
    if frame_count == 0 {
        return Err(corrupt(dir, "the dataset has no frames".to_owned()));
    }
    let columns = columns.clamp(1, frame_count);
    let picks: Vec<usize> = (0..columns)
        .map(|c| {
            if columns == 1 {
                0
            } else {
                c * (frame_count - 1) / (columns - 1)
            }
        })
        .collect();
    let mut rows: Vec<Vec<RgbImage>> = Vec::new();
    for folder in ["rgb", "clean"] {
        if dir.join(folder).is_dir() {
            let row = picks
                .iter()
                .map(|&i| open_rgb(&dir.join(frame_file(folder, i, "png"))))
                .collect::<Result<_, _>>()?;
            rows.push(row);
        }
    }
    if dir.join("depth").is_dir() {
        let row: Vec<Option<RgbImage>> = picks
            .iter()
            .map(|&i| depth_tile(dir, i))
            .collect::<Result<_, _>>()?;
        rows.push(row.into_iter().flatten().collect());
    }
    if dir.join("masks").is_dir() {
        let row: Vec<Option<RgbImage>> = picks
            .iter()
            .map(|&i| mask_tile(&dir.join(frame_file("masks", i, "png"))))
            .collect::<Result<_, _>>()?;
        rows.push(row.into_iter().flatten().collect());
    }
    rows.retain(|r| r.len() == columns);
    let Some(first) = rows.first().and_then(|r| r.first()) else {
        return Err(corrupt(
            dir,
            "no rgb/, clean/, depth/ or masks/ frames to show".to_owned(),
        ));
    };
    let (tw, th) = first.dimensions();
    const GAP: u32 = 2;
    let width = columns as u32 * (tw + GAP) - GAP;
    let height = rows.len() as u32 * (th + GAP) - GAP;
    let mut sheet = RgbImage::from_pixel(width, height, Rgb([24, 24, 24]));
    for (r, row) in rows.iter().enumerate() {
        for (c, tile) in row.iter().enumerate() {
            if tile.dimensions() != (tw, th) {
                return Err(corrupt(dir, "frames of different sizes".to_owned()));
            }
            image::imageops::replace(
                &mut sheet,
                tile,
                i64::from(c as u32 * (tw + GAP)),
                i64::from(r as u32 * (th + GAP)),
            );
        }
    }
    Ok(sheet)
}
