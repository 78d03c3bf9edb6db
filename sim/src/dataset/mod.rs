//! Dataset folders: the layout of DESIGN.md, the manifest, atomic writes, shards and merging.
//!
//! A dataset folder holds `manifest.json`, the airway (`airway.glb/json/ply`), `camera.json`,
//! `poses.tum`, `frames.jsonl` and one file per frame and channel (`rgb/000000.png`, …); a
//! multi-patient set holds one such folder per patient (`patient_000/…`) under one manifest.
//!
//! Three rules make a dataset reproducible and safe to interrupt:
//! - every file is written under a temporary name and renamed into place ([`write_atomic`]), so
//!   a file that exists is complete;
//! - the manifest, which lists every file with its size and sha256, is written last, so a folder
//!   with a manifest is a finished dataset and one without is an interrupted job;
//! - nothing in any file depends on time, thread count or the order work finished in, so a
//!   resumed, sharded-and-merged or re-run job gives the same bytes.
//!
//! Shards: `--shard i/N` splits the frames in contiguous chunks, chunk k going to shard
//! k mod N (patients are split whole when there are several). Each shard writes the shared
//! files (airway, camera, poses) in full, its own frames' files, and the `frames.jsonl` lines of
//! its own frames; [`merge`] checks the shards and joins them into exactly the unsharded files.

mod merge;
mod record;
mod sheet;

use std::fmt;
use std::fs;
use std::io::Read as _;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use serde::{Deserialize, Serialize};
use sha2::{Digest as _, Sha256};

pub use merge::merge;
pub use record::{FrameRecord, LandmarkRecord};
pub use sheet::{contact_sheet, contact_sheet_of};

/// The manifest's file name.
pub const MANIFEST: &str = "manifest.json";
/// The folder inside a dataset where an unfinished job keeps what it needs to resume; removed
/// when the job completes.
pub const PARTIAL_DIR: &str = ".bronchosim-partial";
/// Version of the dataset layout and manifest, bumped on any incompatible change.
pub const DATASET_SCHEMA: u32 = 1;
/// Per-frame folders, in the order datasets list them.
pub const FRAME_DIRS: [&str; 6] = ["rgb", "clean", "depth", "normals", "ids", "masks"];

/// Why a dataset could not be written, read, checked or merged. Paths come last.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// The file system failed.
    #[error("{action} failed ({source}): {path}")]
    Io {
        /// What was being done (`write`, `read`, `rename`).
        action: &'static str,
        /// The underlying error.
        source: std::io::Error,
        /// The file or folder.
        path: PathBuf,
    },
    /// A manifest or record file is not what it should be.
    #[error("{what}: {path}")]
    Corrupt {
        /// What is wrong.
        what: String,
        /// The file.
        path: PathBuf,
    },
    /// The shards given to `merge` do not make one dataset.
    #[error("cannot merge: {reason}")]
    Mismatch {
        /// Which shards disagree, and how.
        reason: String,
    },
    /// A `--shard` value that is not `i/N` with `0 <= i < N`.
    #[error("shard `{value}` is not allowed: allowed `i/N` with N from 1 to 100000 and 0 <= i < N")]
    BadShard {
        /// The rejected text.
        value: String,
    },
}

/// The folder `out` is written in (`.` for a bare name) and the outermost of that folder's
/// ancestors that does not exist yet: what a writer that creates `out`'s parents must remove
/// again when it fails, so that a failed run leaves nothing behind.
pub fn parent_and_first_missing(out: &Path) -> (PathBuf, Option<PathBuf>) {
    let parent = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let missing = parent
        .ancestors()
        .take_while(|a| !a.as_os_str().is_empty() && !a.exists())
        .last()
        .map(Path::to_path_buf);
    (parent, missing)
}

/// The `map_err` closure for an I/O failure of `action` on `path` (as in
/// `fs::create_dir_all(p).map_err(io_err("create folder", p))`).
pub fn io_err<'a>(
    action: &'static str,
    path: &'a Path,
) -> impl FnOnce(std::io::Error) -> DatasetError + 'a {
    move |source| DatasetError::Io {
        action,
        source,
        path: path.to_path_buf(),
    }
}

/// One part of a job split across runs: shard `index` of `count`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// Which shard, from 0.
    pub index: u32,
    /// How many shards.
    pub count: u32,
}

impl Shard {
    /// The whole job as one shard.
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };

    /// Whether work unit `unit` (a frame chunk or a patient) belongs to this shard.
    pub fn owns(&self, unit: usize) -> bool {
        unit % self.count as usize == self.index as usize
    }

    /// Whether this is the whole job.
    pub fn is_whole(&self) -> bool {
        self.count == 1
    }
}

impl FromStr for Shard {
    type Err = DatasetError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || DatasetError::BadShard {
            value: s.to_owned(),
        };
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let index: u32 = i.trim().parse().map_err(|_| bad())?;
        let count: u32 = n.trim().parse().map_err(|_| bad())?;
        if count == 0 || count > 100_000 || index >= count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// A frame's file inside a per-frame folder: `rgb/000042.png`.
pub fn frame_file(folder: &str, index: usize, extension: &str) -> String {
    format!("{folder}/{index:06}.{extension}")
}

/// A patient's folder inside a multi-patient dataset: `patient_003`.
pub fn patient_dir(patient: usize) -> String {
    format!("patient_{patient:03}")
}

/// One file of a dataset as the manifest lists it.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileEntry {
    /// Path relative to the dataset folder, `/`-separated.
    pub path: String,
    /// Size, bytes.
    pub size: u64,
    /// SHA-256 of the contents, lowercase hex.
    pub sha256: String,
}

/// The units and frames of every file, written into each manifest so nobody has to guess.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Conventions {
    /// The world frame poses and the airway are in.
    pub world_frame: String,
    /// The camera frame.
    pub camera_frame: String,
    /// What a pose is.
    pub pose: String,
    /// Time.
    pub time: String,
    /// Pixel coordinates.
    pub pixels: String,
    /// `depth/`.
    pub depth: String,
    /// `normals/`.
    pub normals: String,
    /// `ids/`.
    pub ids: String,
    /// `masks/`: bit → artifact class.
    pub masks: String,
    /// `rgb/` and `clean/`.
    pub rgb: String,
}

impl Conventions {
    /// The conventions of this version of bronchosim, with the mask bits of `mask_bits`
    /// (`(name, bit)` pairs).
    pub fn current(mask_bits: &[(&str, u16)]) -> Conventions {
        let bits: Vec<String> = mask_bits
            .iter()
            .map(|(name, bit)| format!("{name}={bit}"))
            .collect();
        Conventions {
            world_frame: "patient/CT frame LPS (x left, y posterior, z superior), millimetres, \
                          origin at the main carina for generated airways"
                .to_owned(),
            camera_frame: "OpenCV: x right, y down, z along the optical axis".to_owned(),
            pose: "world_from_camera (p_world = R p_camera + t); poses.tum rows are \
                   `t tx ty tz qx qy qz qw`, seconds and millimetres"
                .to_owned(),
            time: "seconds from the start of the flight".to_owned(),
            pixels: "OpenCV: pixel (0, 0) has its centre at (0, 0), u right, v down".to_owned(),
            depth: "camera-frame z of the surface, millimetres, f32; 0 = no surface".to_owned(),
            normals: "camera-frame unit normals facing the lumen (R, G, B = x, y, z); 0 = no \
                      surface"
                .to_owned(),
            ids: "16-bit branch id of airway.json; 65535 = no surface".to_owned(),
            masks: format!(
                "16-bit; bit set = that artifact class changed the pixel: {}",
                bits.join(", ")
            ),
            rgb: "8-bit sRGB; rgb/ with artifacts, clean/ the same view without them".to_owned(),
        }
    }
}

/// The seeds a job derived.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Seeds {
    /// The scenario's seed.
    pub scenario: u64,
    /// Each patient's seed, in patient order.
    pub patients: Vec<u64>,
}

/// `manifest.json`: what a dataset is, how it was made, and every file in it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// [`DATASET_SCHEMA`].
    pub schema: u32,
    /// The bronchosim version that wrote it.
    pub bronchosim_version: String,
    /// The resolved scenario (every default filled in).
    pub scenario: serde_json::Value,
    /// The seeds.
    pub seeds: Seeds,
    /// Which shard this folder is; `None` for a whole (or merged) dataset.
    pub shard: Option<Shard>,
    /// Frames of each patient's flight (all of them, whatever the shard); `null` for a
    /// patient that a shard of a multi-patient job does not hold.
    pub frames: Vec<Option<usize>>,
    /// Units and frames.
    pub conventions: Conventions,
    /// Every file but the manifest, sorted by path.
    pub files: Vec<FileEntry>,
}

impl Manifest {
    /// Reads `dir/manifest.json`.
    pub fn load(dir: &Path) -> Result<Manifest, DatasetError> {
        let path = dir.join(MANIFEST);
        let text = fs::read_to_string(&path).map_err(io_err("read", &path))?;
        let manifest: Manifest =
            serde_json::from_str(&text).map_err(|e| DatasetError::Corrupt {
                what: format!("not a bronchosim manifest ({e})"),
                path: path.clone(),
            })?;
        if manifest.schema != DATASET_SCHEMA {
            return Err(DatasetError::Corrupt {
                what: format!(
                    "manifest schema {} is not supported: allowed {DATASET_SCHEMA}",
                    manifest.schema
                ),
                path,
            });
        }
        Ok(manifest)
    }

    /// The manifest as written: pretty JSON with a final newline.
    pub fn to_json(&self) -> String {
        let mut text = serde_json::to_string_pretty(self).unwrap_or_default();
        text.push('\n');
        text
    }

    /// Writes `dir/manifest.json` atomically.
    pub fn save(&self, dir: &Path) -> Result<(), DatasetError> {
        write_atomic(&dir.join(MANIFEST), self.to_json().as_bytes())
    }

    /// Checks that every listed file exists with its size and hash, and that no other file is
    /// there.
    pub fn verify(&self, dir: &Path) -> Result<(), DatasetError> {
        let on_disk = list_files(dir)?;
        for entry in &on_disk {
            if self
                .files
                .binary_search_by(|e| e.path.cmp(&entry.path))
                .is_err()
            {
                return Err(DatasetError::Corrupt {
                    what: format!("file `{}` is not in the manifest", entry.path),
                    path: dir.join(MANIFEST),
                });
            }
        }
        for entry in &self.files {
            let path = dir.join(&entry.path);
            let found = on_disk.binary_search_by(|e| e.path.cmp(&entry.path));
            let Ok(found) = found else {
                return Err(DatasetError::Corrupt {
                    what: "file listed in the manifest is missing".to_owned(),
                    path,
                });
            };
            let actual = &on_disk[found];
            if actual.size != entry.size || actual.sha256 != entry.sha256 {
                return Err(DatasetError::Corrupt {
                    what: format!(
                        "file differs from the manifest (size {} vs {}, sha256 {} vs {})",
                        actual.size, entry.size, actual.sha256, entry.sha256
                    ),
                    path,
                });
            }
        }
        Ok(())
    }
}

/// Lowercase hex SHA-256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

fn hex(digest: &[u8]) -> String {
    use fmt::Write as _;
    digest.iter().fold(String::with_capacity(64), |mut s, b| {
        let _ = write!(s, "{b:02x}");
        s
    })
}

/// Size and SHA-256 of a file, streamed.
pub fn hash_file(path: &Path) -> Result<(u64, String), DatasetError> {
    let mut file = fs::File::open(path).map_err(io_err("read", path))?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0_u8; 1 << 16];
    let mut size = 0_u64;
    loop {
        let n = file.read(&mut buf).map_err(io_err("read", path))?;
        if n == 0 {
            break;
        }
        size += n as u64;
        hasher.update(&buf[..n]);
    }
    Ok((size, hex(&hasher.finalize())))
}

/// Whether a file name is one of our temporary names (see [`write_atomic`]).
fn is_temporary(name: &str) -> bool {
    name.starts_with('.') && name.contains(".tmp-")
}

/// Writes `bytes` to `path` under a temporary name in the same folder, then renames it into
/// place, so that `path` is either absent or complete whenever the process is killed. Creates
/// the parent folder.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), DatasetError> {
    let parent = path.parent().unwrap_or(Path::new("."));
    fs::create_dir_all(parent).map_err(io_err("create folder", parent))?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = parent.join(format!(".{name}.tmp-{}", std::process::id()));
    fs::write(&tmp, bytes).map_err(io_err("write", &tmp))?;
    fs::rename(&tmp, path).map_err(|source| {
        let _ = fs::remove_file(&tmp);
        DatasetError::Io {
            action: "rename",
            source,
            path: path.to_path_buf(),
        }
    })
}

/// Every file of a dataset folder but the manifest, the resume folder and temporary files,
/// with size and hash, sorted by path.
pub fn list_files(dir: &Path) -> Result<Vec<FileEntry>, DatasetError> {
    let mut paths = Vec::new();
    collect(dir, "", &mut paths)?;
    paths.sort();
    let mut entries: Vec<FileEntry> = paths
        .into_iter()
        .map(|rel| {
            let (size, sha256) = hash_file(&dir.join(&rel))?;
            Ok(FileEntry {
                path: rel,
                size,
                sha256,
            })
        })
        .collect::<Result<_, DatasetError>>()?;
    entries.sort_by(|a, b| a.path.cmp(&b.path));
    Ok(entries)
}

fn collect(root: &Path, rel: &str, out: &mut Vec<String>) -> Result<(), DatasetError> {
    let dir = if rel.is_empty() {
        root.to_path_buf()
    } else {
        root.join(rel)
    };
    let read = fs::read_dir(&dir).map_err(io_err("list", &dir))?;
    for entry in read {
        let entry = entry.map_err(io_err("list", &dir))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if name == PARTIAL_DIR || is_temporary(&name) || (rel.is_empty() && name == MANIFEST) {
            continue;
        }
        let child = if rel.is_empty() {
            name
        } else {
            format!("{rel}/{name}")
        };
        let kind = entry.file_type().map_err(io_err("list", &dir))?;
        if kind.is_dir() {
            collect(root, &child, out)?;
        } else if kind.is_file() {
            out.push(child);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests;
