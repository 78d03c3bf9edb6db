//! Contact sheets: a grid of a dataset's frames, one row per channel, for a person to look at.

use std::path::{Path, PathBuf};

use image::{Rgb, RgbImage};

use super::{DatasetError, Manifest, frame_file, patient_dir};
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

/// The rows a contact sheet can have, top to bottom: folder and the file extensions it may use.
const ROWS: [(&str, &[&str]); 4] = [
    ("rgb", &["png"]),
    ("clean", &["png"]),
    ("depth", &["exr", "png"]),
    ("masks", &["png"]),
];

/// One row to draw: its folder and the extension its frames have.
struct Row {
    folder: &'static str,
    extension: &'static str,
}

/// Why a frame that should be there is not.
fn missing(path: &Path) -> DatasetError {
    corrupt(
        path,
        "frame file is missing (the dataset has this channel, so every frame must have it)"
            .to_owned(),
    )
}

fn open_rgb(path: &Path) -> Result<RgbImage, DatasetError> {
    if !path.is_file() {
        return Err(missing(path));
    }
    image::open(path)
        .map(|i| i.into_rgb8())
        .map_err(|e| corrupt(path, format!("unreadable image ({e})")))
}

fn depth_tile(path: &Path) -> Result<RgbImage, DatasetError> {
    if !path.is_file() {
        return Err(missing(path));
    }
    let (w, h, depth_mm) = if path.extension().is_some_and(|e| e == "exr") {
        crate::images::read_depth_exr(path)
            .map_err(|e| corrupt(path, format!("unreadable depth ({e})")))?
    } else {
        let img = image::open(path)
            .map_err(|e| corrupt(path, format!("unreadable depth ({e})")))?
            .into_luma16();
        let (w, h) = img.dimensions();
        (
            w,
            h,
            img.pixels().map(|p| f32::from(p.0[0]) / 100.0).collect(),
        )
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
    Ok(tile)
}

fn mask_tile(path: &Path) -> Result<RgbImage, DatasetError> {
    if !path.is_file() {
        return Err(missing(path));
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
    Ok(tile)
}

/// A contact sheet of `columns` frames evenly spread over frames `0..frame_count` of the dataset
/// (or patient) folder `dir`: one row each for `rgb/`, `clean/`, `depth/` (log-scaled, near
/// bright) and `masks/` (a colour per artifact class), for the channel folders `dir` has. Frames
/// are separated by a 2-pixel gap. A frame missing from a channel folder is an error naming it.
/// [`contact_sheet_of`] takes the channels from the manifest instead, so that a deleted folder
/// is noticed too.
pub fn contact_sheet(
    dir: &Path,
    frame_count: usize,
    columns: usize,
) -> Result<RgbImage, DatasetError> {
    let rows = ROWS
        .iter()
        .filter(|(folder, _)| dir.join(folder).is_dir())
        .map(|&(folder, extensions)| {
            // The first extension whose first frame is there (depth is EXR or 16-bit PNG).
            let extension = extensions
                .iter()
                .copied()
                .find(|e| dir.join(frame_file(folder, 0, e)).is_file())
                .unwrap_or(extensions[0]);
            Row { folder, extension }
        })
        .collect();
    draw(dir, frame_count, columns, rows)
}

/// The contact sheet of patient `patient` of the dataset in `dataset` whose manifest is
/// `manifest`, as [`contact_sheet`] draws it, with one row per channel the manifest lists: a
/// listed channel whose folder or frame is gone is an error naming the missing file. A shard is
/// refused: it holds only some of the frames.
pub fn contact_sheet_of(
    dataset: &Path,
    manifest: &Manifest,
    patient: usize,
    columns: usize,
) -> Result<RgbImage, DatasetError> {
    if let Some(shard) = manifest.shard {
        return Err(corrupt(
            dataset,
            format!(
                "this folder is shard {shard} of a dataset (of {} shards) and holds only its own \
                 frames: join the shards with `bronchosim merge` first and draw the merged folder",
                shard.count
            ),
        ));
    }
    let Some(frame_count) = manifest.frames.get(patient).copied().flatten() else {
        return Err(corrupt(
            dataset,
            format!(
                "patient {patient} is not in this dataset (it has {} patients)",
                manifest.frames.len()
            ),
        ));
    };
    let (dir, prefix) = if manifest.frames.len() > 1 {
        (
            dataset.join(patient_dir(patient)),
            format!("{}/", patient_dir(patient)),
        )
    } else {
        (dataset.to_path_buf(), String::new())
    };
    let rows = ROWS
        .iter()
        .filter_map(|&(folder, extensions)| {
            let listed = format!("{prefix}{folder}/");
            let extension = manifest.files.iter().find_map(|f| {
                let name = f.path.strip_prefix(&listed)?;
                extensions
                    .iter()
                    .copied()
                    .find(|e| name.ends_with(&format!(".{e}")))
            })?;
            Some(Row { folder, extension })
        })
        .collect();
    draw(&dir, frame_count, columns, rows)
}

/// Draws the sheet of `rows` for `columns` frames of `0..frame_count` in `dir`.
fn draw(
    dir: &Path,
    frame_count: usize,
    columns: usize,
    rows: Vec<Row>,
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
    if rows.is_empty() {
        return Err(corrupt(
            dir,
            "no rgb/, clean/, depth/ or masks/ frames to show".to_owned(),
        ));
    }
    // Every tile with the file it came from, so that a size mismatch can name it.
    let mut tiles: Vec<Vec<(PathBuf, RgbImage)>> = Vec::with_capacity(rows.len());
    for row in &rows {
        let mut line = Vec::with_capacity(columns);
        for &i in &picks {
            let path = dir.join(frame_file(row.folder, i, row.extension));
            let tile = match row.folder {
                "depth" => depth_tile(&path)?,
                "masks" => mask_tile(&path)?,
                _ => open_rgb(&path)?,
            };
            line.push((path, tile));
        }
        tiles.push(line);
    }
    let (first_path, first) = &tiles[0][0];
    let (tw, th) = first.dimensions();
    for (path, tile) in tiles.iter().flatten() {
        if tile.dimensions() != (tw, th) {
            let (w, h) = tile.dimensions();
            return Err(corrupt(
                path,
                format!(
                    "frames of different sizes: this one is {w}×{h} px but {} is {tw}×{th} px",
                    first_path.display()
                ),
            ));
        }
    }
    const GAP: u32 = 2;
    let width = columns as u32 * (tw + GAP) - GAP;
    let height = tiles.len() as u32 * (th + GAP) - GAP;
    let mut sheet = RgbImage::from_pixel(width, height, Rgb([24, 24, 24]));
    for (r, row) in tiles.iter().enumerate() {
        for (c, (_, tile)) in row.iter().enumerate() {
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
