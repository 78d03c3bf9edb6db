//! The `[output]` section, and paths that can never leave the output folder.

use std::fs;
use std::path::{Component, Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::Problem;

/// A path inside the output folder, as written in a scenario (`/`-separated). Checked by
/// [`OutputPath::check`]: relative, no `..`, no drive or root, no backslashes or control
/// characters, so that joining it onto the output folder stays inside that folder.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct OutputPath(pub String);

/// Longest output-relative path, bytes.
const MAX_PATH_BYTES: usize = 255;

impl OutputPath {
    /// Why this path could leave the output folder (or is not a path at all), if it could.
    pub fn check(&self) -> Result<(), String> {
        let s = self.0.as_str();
        if s.is_empty() {
            return Err("it is empty".to_owned());
        }
        if s.len() > MAX_PATH_BYTES {
            return Err(format!("it is longer than {MAX_PATH_BYTES} bytes"));
        }
        if s.starts_with('/') {
            return Err("it is absolute".to_owned());
        }
        if s.contains('\\') {
            return Err("it contains `\\`; separate folders with `/`".to_owned());
        }
        if s.contains(':') {
            return Err("it contains `:` (a drive or stream name on Windows)".to_owned());
        }
        if s.chars().any(char::is_control) {
            return Err("it contains a control character".to_owned());
        }
        if s.starts_with('~') {
            return Err("it starts with `~`, which is not expanded".to_owned());
        }
        for component in Path::new(s).components() {
            match component {
                Component::Normal(name) => check_folder_name(&name.to_string_lossy())?,
                Component::CurDir => {}
                Component::ParentDir => return Err("it contains `..`".to_owned()),
                Component::RootDir | Component::Prefix(_) => {
                    return Err("it is absolute".to_owned());
                }
            }
        }
        Ok(())
    }

    /// The path inside `out_dir`, after checking it again (a value built in code has not been
    /// through the scenario checks).
    pub fn join_onto(&self, out_dir: &Path) -> Result<PathBuf, String> {
        self.check()?;
        let mut path = out_dir.to_path_buf();
        for part in self.0.split('/').filter(|p| !p.is_empty() && *p != ".") {
            path.push(part);
        }
        Ok(path)
    }

    /// The [`Problem`] for field `field` if this path is unsafe.
    pub(crate) fn problem(&self, field: &str) -> Option<Problem> {
        self.check().err().map(|reason| Problem::UnsafePath {
            field: field.to_owned(),
            value: format!("{:?}", self.0),
            reason,
        })
    }
}

/// Checks that `dir` can take a command's outputs: a missing folder is fine (the command creates
/// it), a file is not, and neither is a folder with something in it unless `force` is on
/// (`replaced` says what `--force` would replace). `error(reason, dir)` builds the command's own
/// error.
pub(crate) fn check_out_dir<E>(
    dir: &Path,
    force: bool,
    replaced: &str,
    error: impl FnOnce(String, PathBuf) -> E,
) -> Result<(), E> {
    if dir.is_file() {
        return Err(error(
            "--out must be a folder, but a file is there".to_owned(),
            dir.to_path_buf(),
        ));
    }
    let non_empty = fs::read_dir(dir).is_ok_and(|mut r| r.next().is_some());
    if non_empty && !force {
        return Err(error(
            format!("output folder is not empty (pass --force to replace {replaced})"),
            dir.to_path_buf(),
        ));
    }
    Ok(())
}

/// Device names Windows reserves in every folder (`NUL`, `COM1.txt`): a path through one
/// writes to the device, not to a file in the output folder.
const WINDOWS_DEVICES: [&str; 4] = ["CON", "PRN", "AUX", "NUL"];

/// Why one `/`-separated part of an output path is unsafe on some system, if it is. Windows
/// drops trailing dots and spaces from every part (so `.. ` and `...` would become `..` or
/// `.`, and `a.` the same folder as `a`) and maps device names to devices.
pub(crate) fn check_folder_name(name: &str) -> Result<(), String> {
    if name.ends_with(['.', ' ']) {
        return Err(format!(
            "`{name}` ends with `.` or a space, which Windows drops (`.. ` would become `..`)"
        ));
    }
    let stem = name.split('.').next().unwrap_or(name).trim_end_matches(' ');
    let upper = stem.to_ascii_uppercase();
    // COM0-COM9 and LPT0-LPT9, and the superscript digits Windows also reserves.
    let numbered = ["COM", "LPT"].iter().any(|prefix| {
        upper.strip_prefix(prefix).is_some_and(|n| {
            let mut digits = n.chars();
            digits
                .next()
                .is_some_and(|c| c.is_ascii_digit() || matches!(c, '\u{b9}' | '\u{b2}' | '\u{b3}'))
                && digits.next().is_none()
        })
    });
    if WINDOWS_DEVICES.contains(&upper.as_str()) || numbered {
        return Err(format!(
            "`{name}` is a device name on Windows (CON, PRN, AUX, NUL, COM0-9, LPT0-9), not a \
             folder"
        ));
    }
    Ok(())
}

/// A per-run file of a dataset besides the per-frame images (DESIGN.md, "File formats").
/// `manifest.json` is always written and is not listed here.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutputFile {
    /// `airway.glb`: the mesh and centerlines as glTF 2.0.
    AirwayGlb,
    /// `airway.json`: the tree.
    AirwayJson,
    /// `airway.ply`: the mesh as PLY.
    AirwayPly,
    /// `camera.json`: the resolved camera.
    Camera,
    /// `poses.tum`: the true poses, readable by evo.
    Poses,
    /// `frames.jsonl`: per-frame labels.
    Frames,
}

impl OutputFile {
    /// Every file, in the order datasets list them.
    pub const ALL: [OutputFile; 6] = [
        OutputFile::AirwayGlb,
        OutputFile::AirwayJson,
        OutputFile::AirwayPly,
        OutputFile::Camera,
        OutputFile::Poses,
        OutputFile::Frames,
    ];

    /// The name as written in `output.files`.
    pub fn as_str(self) -> &'static str {
        match self {
            OutputFile::AirwayGlb => "airway_glb",
            OutputFile::AirwayJson => "airway_json",
            OutputFile::AirwayPly => "airway_ply",
            OutputFile::Camera => "camera",
            OutputFile::Poses => "poses",
            OutputFile::Frames => "frames",
        }
    }
}

/// How `depth/` frames are stored.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DepthFormat {
    /// OpenEXR, one f32 channel `Z`, millimetres (DESIGN.md's format).
    #[default]
    Exr,
    /// 16-bit PNG in units of 0.01 mm (0 = no surface; at most 655.35 mm), for tools without
    /// an EXR reader.
    Png16,
}

/// How `normals/` frames are stored.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NormalsFormat {
    /// OpenEXR, three f32 channels, camera frame (DESIGN.md's format).
    #[default]
    Exr,
    /// 8-bit RGB PNG of `(n + 1) / 2`.
    Png,
}

fn all_files() -> Vec<OutputFile> {
    OutputFile::ALL.to_vec()
}

fn default_chunk() -> u32 {
    100
}

/// The `[output]` section: what is written where inside the output folder (`--out DIR`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputSpec {
    /// A folder inside the output folder to write the dataset into; absent: the output folder
    /// itself.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub subdir: Option<OutputPath>,
    /// The per-run files to write besides `manifest.json` (default all).
    #[serde(default = "all_files")]
    pub files: Vec<OutputFile>,
    /// Storage of depth frames (default `exr`).
    #[serde(default)]
    pub depth_format: DepthFormat,
    /// Storage of normal frames (default `exr`).
    #[serde(default)]
    pub normals_format: NormalsFormat,
    /// Frames are split between `--shard i/N` runs in contiguous chunks of this many frames,
    /// chunk k going to shard k mod N (patients are split whole when there are several).
    #[serde(default = "default_chunk")]
    pub shard_chunk_frames: u32,
}

impl Default for OutputSpec {
    fn default() -> Self {
        Self {
            subdir: None,
            files: all_files(),
            depth_format: DepthFormat::Exr,
            normals_format: NormalsFormat::Exr,
            shard_chunk_frames: default_chunk(),
        }
    }
}

impl OutputSpec {
    /// Checks the section.
    pub fn validate(&self) -> Result<(), Problem> {
        if let Some(p) = self
            .subdir
            .as_ref()
            .and_then(|s| s.problem("output.subdir"))
        {
            return Err(p);
        }
        for (i, f) in self.files.iter().enumerate() {
            if self.files[..i].contains(f) {
                return Err(Problem::OutOfRange {
                    field: format!("output.files[{i}]"),
                    value: format!("{:?}", f.as_str()),
                    allowed: "each file at most once".to_owned(),
                });
            }
        }
        if !(1..=1_000_000).contains(&self.shard_chunk_frames) {
            return Err(Problem::OutOfRange {
                field: "output.shard_chunk_frames".to_owned(),
                value: self.shard_chunk_frames.to_string(),
                allowed: "1 to 1000000".to_owned(),
            });
        }
        Ok(())
    }

    /// The folder the dataset goes into, given the output folder.
    pub fn dataset_dir(&self, out_dir: &Path) -> Result<PathBuf, String> {
        match &self.subdir {
            Some(p) => p.join_onto(out_dir),
            None => Ok(out_dir.to_path_buf()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_stay_inside() {
        for ok in [
            "run1",
            "sets/run-1",
            "./a/b",
            "a/./b",
            "a b",
            ".hidden",
            "a.b/c",
            "console",
            "com10",
            "nul-run",
            "ünïcødé",
        ] {
            let p = OutputPath(ok.to_owned());
            p.check().expect(ok);
            let joined = p.join_onto(Path::new("/data/out")).expect(ok);
            assert!(joined.starts_with("/data/out"), "{ok} -> {joined:?}");
            assert!(!joined.components().any(|c| c == Component::ParentDir));
        }
        for bad in [
            "",
            "/etc",
            "..",
            "../x",
            "a/../../x",
            "a/..",
            "C:\\x",
            "c:x",
            "a\\..\\x",
            "~/x",
            "a\u{0}b",
            "a\nb",
            // Windows drops trailing dots and spaces: these would climb out or alias.
            ".. /x",
            "a/.. /.. /x",
            "...",
            "a/.../b",
            "run.",
            "run ",
            // Windows device names, in any case and with any extension.
            "NUL",
            "a/con",
            "Com1.txt",
            "lpt9/x",
            "aux .json",
            "COM\u{b9}",
        ] {
            let p = OutputPath(bad.to_owned());
            assert!(p.check().is_err(), "{bad:?} accepted");
            assert!(
                p.join_onto(Path::new("/data/out")).is_err(),
                "{bad:?} joined"
            );
        }
    }
}
