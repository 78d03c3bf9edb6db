//! Writing an output folder so that a failure leaves nothing half-written behind.
//!
//! Files are written into a hidden staging folder beside the target and moved into place only
//! when the whole job succeeded; on error the staging folder is removed.

use std::fs;
use std::path::{Path, PathBuf};

use anyhow::Context as _;

/// A staging folder that becomes (or fills) `target` on [`Staged::commit`], and is deleted if
/// dropped uncommitted.
pub struct Staged {
    staging: PathBuf,
    target: PathBuf,
    committed: bool,
}

impl Staged {
    /// Prepares to write into `target`. Refuses a target that is a file, and a non-empty target
    /// folder unless `force` (then files of the same names are replaced).
    pub fn new(target: &Path, force: bool) -> anyhow::Result<Self> {
        if target.is_file() {
            anyhow::bail!(
                "--out must be a folder, but a file is there: {}",
                target.display()
            );
        }
        if !force && target.is_dir() && fs::read_dir(target)?.next().is_some() {
            anyhow::bail!(
                "output folder is not empty (pass --force to replace its files): {}",
                target.display()
            );
        }
        let parent = match target.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let name = target
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "out".to_owned());
        fs::create_dir_all(&parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
        let staging = parent.join(format!(".{name}.partial-{}", std::process::id()));
        if staging.exists() {
            fs::remove_dir_all(&staging)?;
        }
        fs::create_dir_all(&staging)
            .with_context(|| format!("cannot create {}", staging.display()))?;
        Ok(Self {
            staging,
            target: target.to_path_buf(),
            committed: false,
        })
    }

    /// The folder to write into.
    pub fn dir(&self) -> &Path {
        &self.staging
    }

    /// Moves every staged file into the target folder.
    pub fn commit(mut self) -> anyhow::Result<PathBuf> {
        fs::create_dir_all(&self.target)
            .with_context(|| format!("cannot create {}", self.target.display()))?;
        let mut entries: Vec<_> = fs::read_dir(&self.staging)?
            .collect::<Result<Vec<_>, _>>()?
            .into_iter()
            .map(|e| e.path())
            .collect();
        entries.sort();
        for from in entries {
            let Some(file_name) = from.file_name() else {
                continue;
            };
            let to = self.target.join(file_name);
            if to.is_dir() {
                fs::remove_dir_all(&to)?;
            }
            fs::rename(&from, &to)
                .with_context(|| format!("cannot move {} to {}", from.display(), to.display()))?;
        }
        fs::remove_dir_all(&self.staging)?;
        self.committed = true;
        Ok(self.target.clone())
    }
}

impl Drop for Staged {
    fn drop(&mut self) {
        if !self.committed {
            let _ = fs::remove_dir_all(&self.staging);
        }
    }
}
