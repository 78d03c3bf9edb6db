//! Joining the shards of one job into the dataset an unsharded run writes.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use super::{
    DatasetError, FileEntry, MANIFEST, Manifest, PARTIAL_DIR, io_err, list_files, write_atomic,
};

/// Whether a manifest path is a `frames.jsonl` (the only file shards split by lines), and which
/// patient it belongs to.
fn jsonl_patient(path: &str) -> Option<usize> {
    if path == "frames.jsonl" {
        return Some(0);
    }
    let folder = path.strip_suffix("/frames.jsonl")?;
    folder.strip_prefix("patient_")?.parse().ok()
}

fn mismatch(reason: String) -> DatasetError {
    DatasetError::Mismatch { reason }
}

/// Checks the shard folders (one job: same scenario, seeds and version; every shard `i/N` once;
/// every file as its manifest says) and writes their union into `out`, which must not exist or
/// be empty: shared files once (they must be identical), per-frame files from their shard, and
/// each `frames.jsonl` with the lines of every shard in frame order. The result, manifest
/// included, is byte-identical to the unsharded run's. On error nothing is left in `out`.
pub fn merge(shard_dirs: &[PathBuf], out: &Path) -> Result<Manifest, DatasetError> {
    if shard_dirs.is_empty() {
        return Err(mismatch("no shard folders given".to_owned()));
    }
    let manifests: Vec<Manifest> = shard_dirs
        .iter()
        .map(|d| load_shard(d))
        .collect::<Result<_, _>>()?;
    let first = &manifests[0];
    let Some(shard0) = first.shard else {
        return Err(mismatch(format!(
            "{} is a whole dataset, not a shard",
            shard_dirs[0].display()
        )));
    };
    let count = shard0.count as usize;
    let mut seen = vec![None::<&Path>; count];
    for (m, dir) in manifests.iter().zip(shard_dirs) {
        let Some(shard) = m.shard else {
            return Err(mismatch(format!(
                "{} is a whole dataset, not a shard",
                dir.display()
            )));
        };
        if shard.count as usize != count {
            return Err(mismatch(format!(
                "{} is shard {shard} but {} is shard {shard0}: different shard counts",
                dir.display(),
                shard_dirs[0].display()
            )));
        }
        let same_job = m.schema == first.schema
            && m.bronchosim_version == first.bronchosim_version
            && m.scenario == first.scenario
            && m.seeds == first.seeds
            && m.frames.len() == first.frames.len()
            && m.conventions == first.conventions;
        if !same_job {
            return Err(mismatch(format!(
                "{} and {} come from different jobs (scenario, seeds or bronchosim version differ)",
                dir.display(),
                shard_dirs[0].display()
            )));
        }
        if let Some(other) = seen[shard.index as usize].replace(dir) {
            return Err(mismatch(format!(
                "shard {shard} is given twice: {} and {}",
                other.display(),
                dir.display()
            )));
        }
    }
    if let Some(missing) = seen.iter().position(Option::is_none) {
        return Err(mismatch(format!(
            "shard {missing}/{count} is missing (every shard of the job must be given)"
        )));
    }
    for (m, dir) in manifests.iter().zip(shard_dirs) {
        m.verify(dir)?;
    }
    // Each patient's frame count, from the shards that hold it (they must agree).
    let mut frames = vec![None; first.frames.len()];
    for (m, dir) in manifests.iter().zip(shard_dirs) {
        for (p, (have, theirs)) in frames.iter_mut().zip(&m.frames).enumerate() {
            match (*have, *theirs) {
                (Some(a), Some(b)) if a != b => {
                    return Err(mismatch(format!(
                        "patient {p} has {a} frames in one shard and {b} in {}",
                        dir.display()
                    )));
                }
                (None, Some(b)) => *have = Some(b),
                _ => {}
            }
        }
    }
    if let Some(p) = frames.iter().position(Option::is_none) {
        return Err(mismatch(format!("no shard holds patient {p}")));
    }

    // Plan the union: path → where it comes from; frames.jsonl lines per path.
    let mut sources: BTreeMap<&str, (&FileEntry, &Path)> = BTreeMap::new();
    let mut jsonl: BTreeMap<&str, Vec<(usize, String)>> = BTreeMap::new();
    for (m, dir) in manifests.iter().zip(shard_dirs) {
        for entry in &m.files {
            if jsonl_patient(&entry.path).is_some() {
                let path = dir.join(&entry.path);
                let text = fs::read_to_string(&path).map_err(io_err("read", &path))?;
                let lines = jsonl.entry(entry.path.as_str()).or_default();
                for line in text.lines().filter(|l| !l.is_empty()) {
                    let index = serde_json::from_str::<serde_json::Value>(line)
                        .ok()
                        .and_then(|v| v.get("index").and_then(serde_json::Value::as_u64))
                        .ok_or_else(|| DatasetError::Corrupt {
                            what: "a line without a frame `index`".to_owned(),
                            path: path.clone(),
                        })?;
                    lines.push((index as usize, format!("{line}\n")));
                }
                continue;
            }
            match sources.get(entry.path.as_str()) {
                Some((other, other_dir)) if other.sha256 != entry.sha256 => {
                    return Err(mismatch(format!(
                        "`{}` differs between {} and {}",
                        entry.path,
                        other_dir.display(),
                        dir.display()
                    )));
                }
                Some(_) => {}
                None => {
                    sources.insert(entry.path.as_str(), (entry, dir.as_path()));
                }
            }
        }
    }
    for (path, lines) in &mut jsonl {
        lines.sort_by_key(|(i, _)| *i);
        let patient = jsonl_patient(path).unwrap_or(0);
        let expected = frames.get(patient).copied().flatten().unwrap_or(0);
        let indices: Vec<usize> = lines.iter().map(|(i, _)| *i).collect();
        if indices != (0..expected).collect::<Vec<_>>() {
            return Err(mismatch(format!(
                "`{path}` does not hold frames 0..{expected} exactly once across the shards \
                 (got {} lines)",
                indices.len()
            )));
        }
    }

    let (staging, created) = staging_dir(out)?;
    let result = (|| {
        for (path, (_, dir)) in &sources {
            let from = dir.join(path);
            let to = staging.join(path);
            if let Some(parent) = to.parent() {
                fs::create_dir_all(parent).map_err(io_err("create folder", parent))?;
            }
            // A hard link costs nothing for the large per-frame files; fall back to a copy
            // across file systems.
            if fs::hard_link(&from, &to).is_err() {
                fs::copy(&from, &to).map_err(io_err("copy", &from))?;
            }
        }
        for (path, lines) in &jsonl {
            let text: String = lines.iter().map(|(_, l)| l.as_str()).collect();
            write_atomic(&staging.join(path), text.as_bytes())?;
        }
        let manifest = Manifest {
            shard: None,
            frames: frames.clone(),
            files: list_files(&staging)?,
            ..first.clone()
        };
        manifest.save(&staging)?;
        if out.exists() {
            fs::remove_dir(out).map_err(io_err("replace empty folder", out))?;
        }
        fs::rename(&staging, out).map_err(io_err("rename", out))?;
        Ok(manifest)
    })();
    if result.is_err() {
        let _ = fs::remove_dir_all(&staging);
        // The folders made for `out`'s parent hold nothing else: nothing of this run is left.
        if let Some(created) = created {
            let _ = fs::remove_dir_all(created);
        }
    }
    result
}

/// The manifest of the shard folder `dir`; a folder without one is named as not a shard (with
/// what it is instead, where that is clear) rather than reported as an unreadable file.
fn load_shard(dir: &Path) -> Result<Manifest, DatasetError> {
    if !dir.join(MANIFEST).is_file() {
        let what = if !dir.exists() {
            "no such folder"
        } else if !dir.is_dir() {
            "a file, not a folder"
        } else if dir.join("bench.json").is_file() {
            "no manifest.json; it holds a bench.json: join bench shards with `bronchosim bench \
             --merge`"
        } else if dir.join(PARTIAL_DIR).is_dir() {
            "no manifest.json: its `generate` job did not finish; re-run it to resume"
        } else {
            "no manifest.json"
        };
        return Err(mismatch(format!(
            "not a dataset shard: {} ({what})",
            dir.display()
        )));
    }
    Manifest::load(dir)
}

/// A fresh staging folder beside `out`, and the outermost folder created for `out`'s parent, if
/// one was; refuses an `out` that is a file or a non-empty folder.
fn staging_dir(out: &Path) -> Result<(PathBuf, Option<PathBuf>), DatasetError> {
    if out.is_file() {
        return Err(mismatch(format!(
            "--out must be a folder, but a file is there: {}",
            out.display()
        )));
    }
    if out.is_dir() {
        let mut entries = fs::read_dir(out).map_err(io_err("list", out))?;
        if entries.next().is_some() {
            return Err(mismatch(format!(
                "output folder is not empty: {}",
                out.display()
            )));
        }
    }
    let (parent, created) = super::parent_and_first_missing(out);
    fs::create_dir_all(&parent).map_err(io_err("create folder", &parent))?;
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "merged".to_owned());
    let staging = parent.join(format!(".{name}.merge-{}", std::process::id()));
    if staging.exists() {
        fs::remove_dir_all(&staging).map_err(io_err("remove", &staging))?;
    }
    fs::create_dir_all(&staging).map_err(io_err("create folder", &staging))?;
    Ok((staging, created))
}
