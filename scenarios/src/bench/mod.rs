//! The closed-loop bench: suites of cases (scenario × methods), run deterministically, scored
//! like the paper's Tables 1 and 2, with plots and a self-contained HTML report.
//!
//! A case's frames and cues are made once and every method tracks the same cues
//! ([`crate::run::fly`]), so methods differ by their settings alone and a case costs one
//! simulation however many methods it has. Cases run in parallel; each tracker runs in frame
//! order, so every figure but the timings is the same at any thread count, sharded or not.
//!
//! Outputs of `bronchosim bench --suite NAME --out DIR`:
//! - `bench.json`: the suite, the shard and every case's figures per method (what
//!   [`merge`] joins);
//! - `table.md`, `table.json`: the pooled tables (frames of all cases together), unfiltered and
//!   filtered (non-degraded frames), recovery statistics, time per frame, bound misses;
//! - `report.html`: the tables and each case's plots, no server needed;
//! - `junit.xml`: one test case per (case, method) and per pooled bound;
//! - `cases/<case>/<method>/`: `gt.tum`, `est.tum`, `errors.csv`, `metrics.json`, as
//!   `bronchosim run` writes them; `cases/<case>/*.png`: the case's plots.

mod report;
mod suite;
mod table;

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use bronchosim::dataset::{DatasetError, Shard, write_atomic};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

pub use report::write_case_plots;
pub use suite::{BUILTIN, Case, CaseSpec, Method, Suite, SuiteError, builtin};
pub use table::{MethodTable, Pooled, Tables, miss_line, pool};

use crate::expect::{Miss, Observed};
use crate::output::check_out_dir;
use crate::run::{MethodSpec, RunError, RunProgress, fly};

/// `bench.json`'s schema version.
pub const BENCH_SCHEMA: u32 = 1;

/// How far a bench is.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum BenchProgress {
    /// A case started (its id, frames).
    CaseStarted(String),
    /// Frames simulated and tracked, over all cases of the shard.
    Frames {
        /// Done so far.
        done: usize,
    },
    /// A case finished.
    CaseDone(String),
}

/// Options of a bench run.
#[derive(Clone, Debug)]
pub struct BenchOptions {
    /// Which cases this run takes.
    pub shard: Shard,
    /// Replace the files of a non-empty output folder.
    pub force: bool,
}

/// One method's figures in one case: the run's report and the sums tables pool.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MethodResult {
    /// The method.
    pub method: Method,
    /// Pooling sums over all frames.
    pub all: Pooled,
    /// Pooling sums over the non-degraded frames.
    pub filtered: Pooled,
    /// Frames from the end of each degradation to the first frame back under 5 mm
    /// (`None` = never recovered).
    pub recovery_frames: Vec<Option<usize>>,
    /// Re-initialisations.
    pub reinit_count: usize,
    /// Frames marked failed.
    pub failed_frames: usize,
    /// Tracking time, ms, summed over frames (the only figure that differs between runs).
    pub ms_total: f64,
    /// Median tracking time per frame, ms.
    pub ms_median: f64,
    /// Case bounds the method missed.
    pub missed: Vec<Miss>,
}

/// One case's figures.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CaseResult {
    /// The case id (its folder under `cases/`).
    pub id: String,
    /// Its position in the suite.
    pub index: usize,
    /// The scenario file it came from.
    pub scenario: String,
    /// Frames of the flight.
    pub frames: usize,
    /// Degraded frames.
    pub degraded_frames: usize,
    /// Cue calibration of the case: AbsRel and F1 on clean frames.
    pub depth_absrel: Option<f64>,
    /// Landmark F1 on clean frames.
    pub landmark_f1: Option<f64>,
    /// Per method, in suite order.
    pub methods: Vec<MethodResult>,
}

/// `bench.json`: what a bench (or one shard of it) measured.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BenchFile {
    /// [`BENCH_SCHEMA`].
    pub schema: u32,
    /// The crate version that wrote it.
    pub bronchosim_version: String,
    /// The suite as it was run.
    pub suite: Suite,
    /// The shard (`None` once merged or when run whole).
    pub shard: Option<String>,
    /// The cases this file holds, in suite order.
    pub cases: Vec<CaseResult>,
}

/// Why a bench failed.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// The suite is unknown or invalid.
    #[error("{0}")]
    Suite(#[from] SuiteError),
    /// The output folder cannot be used.
    #[error("{reason}: {path}")]
    Output {
        /// What is wrong and which flag to pass.
        reason: String,
        /// The folder.
        path: PathBuf,
    },
    /// A case failed.
    #[error("case `{case}`: {source}")]
    Case {
        /// The case id.
        case: String,
        /// Why.
        source: RunError,
    },
    /// Shards do not fit together.
    #[error("merge: {0}")]
    Merge(String),
    /// A file could not be read, parsed or written.
    #[error("{0}")]
    Dataset(#[from] DatasetError),
}

impl BenchError {
    /// Whether the error is the user's input (exit code 2).
    pub fn is_bad_input(&self) -> bool {
        match self {
            BenchError::Suite(_) | BenchError::Output { .. } | BenchError::Merge(_) => true,
            BenchError::Case { source, .. } => source.is_bad_input(),
            BenchError::Dataset(DatasetError::Io { .. }) => false,
            BenchError::Dataset(_) => true,
        }
    }
}

/// What a finished bench produced.
#[derive(Clone, Debug)]
pub struct BenchSummary {
    /// `bench.json`.
    pub file: BenchFile,
    /// The pooled tables.
    pub tables: Tables,
    /// Every bound missed, case or pooled, as `(where, miss)`.
    pub missed: Vec<(String, Miss)>,
}

/// Runs the cases of `suite` that `options.shard` owns and writes the outputs into `out_dir`.
pub fn run_suite(
    suite: &Suite,
    out_dir: &Path,
    options: &BenchOptions,
    progress: &(dyn Fn(BenchProgress) + Sync),
) -> Result<BenchSummary, BenchError> {
    let file_name = format!("suite {}", suite.name);
    let cases = suite.resolve(&file_name)?;
    check_out_dir(
        out_dir,
        options.force,
        "the bench's files",
        |reason, path| BenchError::Output { reason, path },
    )?;
    let owned: Vec<(usize, &Case)> = cases
        .iter()
        .enumerate()
        .filter(|(i, _)| options.shard.owns(*i))
        .collect();
    let done = Mutex::new(0usize);
    let results: Vec<CaseResult> = owned
        .par_iter()
        .map(|(index, case)| {
            progress(BenchProgress::CaseStarted(case.id.clone()));
            let last = Mutex::new(0usize);
            let on_frames = |p: RunProgress| {
                if let RunProgress::Frames { done: d, .. } = p {
                    let mut last = last.lock().unwrap_or_else(|e| e.into_inner());
                    let mut total = done.lock().unwrap_or_else(|e| e.into_inner());
                    *total += d - *last;
                    *last = d;
                    progress(BenchProgress::Frames { done: *total });
                }
            };
            let r =
                run_case(*index, case, out_dir, &on_frames).map_err(|source| BenchError::Case {
                    case: case.id.clone(),
                    source,
                });
            progress(BenchProgress::CaseDone(case.id.clone()));
            r
        })
        .collect::<Result<_, _>>()?;
    let file = BenchFile {
        schema: BENCH_SCHEMA,
        bronchosim_version: env!("CARGO_PKG_VERSION").to_owned(),
        suite: suite.clone(),
        shard: (options.shard != Shard::WHOLE).then(|| options.shard.to_string()),
        cases: results,
    };
    finish(out_dir, file)
}

/// Frames of every case of `suite` owned by `shard`, for a progress bar's length. Plans no
/// flight: cases whose length is not fixed count as `None`.
pub fn planned_frames(suite: &Suite, shard: Shard) -> Result<Option<usize>, BenchError> {
    let cases = suite.resolve(&format!("suite {}", suite.name))?;
    let mut total = 0usize;
    for (i, c) in cases.iter().enumerate() {
        if !shard.owns(i) {
            continue;
        }
        let fps = c.scenario.camera().map_or(15.0, |cam| cam.fps);
        match (c.scenario.flight.frames, c.scenario.flight.duration_s) {
            (Some(f), _) => total += f as usize,
            (None, Some(d)) => total += (d * fps).round() as usize,
            _ => return Ok(None),
        }
    }
    Ok(Some(total))
}

fn run_case(
    index: usize,
    case: &Case,
    out_dir: &Path,
    progress: &(dyn Fn(RunProgress) + Sync),
) -> Result<CaseResult, RunError> {
    let methods: Vec<MethodSpec> = case
        .methods
        .iter()
        .map(|m| MethodSpec {
            name: m.name().to_owned(),
            params: m.params(&case.scenario.tracker),
        })
        .collect();
    // Library scenarios are compiled in; paths inside them are relative to the library folder.
    let scenario_dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("library");
    let flown = fly(&case.scenario, &methods, &scenario_dir, 0, progress)?;
    let case_dir = out_dir.join("cases").join(&case.id);
    let mut results = Vec::with_capacity(methods.len());
    let mut reports = Vec::with_capacity(methods.len());
    for (k, method) in case.methods.iter().enumerate() {
        let expect = case.expect.get(method).cloned().unwrap_or_default();
        let (errors, report) = crate::run::report(&flown, k, &expect)?;
        crate::run::write_method_outputs(
            &case_dir.join(method.name()),
            &flown,
            k,
            &errors,
            &report,
        )?;
        let degraded: Vec<bool> = flown.truth.iter().map(|t| t.degraded).collect();
        let err_mm: Vec<f64> = errors.iter().map(|e| e.error_mm).collect();
        let track = &flown.tracks[k].1;
        results.push(MethodResult {
            method: *method,
            all: Pooled::of(&err_mm, |_| true),
            filtered: Pooled::of(&err_mm, |i| !degraded[i]),
            recovery_frames: report.recovery_frames.clone(),
            reinit_count: report.reinit_count,
            failed_frames: report.failed_frames,
            ms_total: track.iter().map(|t| t.ms).sum(),
            ms_median: report.ms_per_frame.median,
            missed: report.expect_missed.clone(),
        });
        reports.push(report);
    }
    if let Ok(toml) = case.scenario.to_toml() {
        write_atomic(&case_dir.join("scenario.toml"), toml.as_bytes())?;
    }
    report::case_plots(&case_dir, &flown, &reports).map_err(RunError::Metrics)?;
    Ok(CaseResult {
        id: case.id.clone(),
        index,
        scenario: flown.scenario.clone(),
        frames: flown.truth.len(),
        degraded_frames: flown.truth.iter().filter(|t| t.degraded).count(),
        depth_absrel: flown.cue_quality.depth_absrel,
        landmark_f1: flown.cue_quality.landmark_f1,
        methods: results,
    })
}

/// Writes `bench.json`, the tables, `junit.xml` and `report.html` for the cases of `file`.
fn finish(out_dir: &Path, file: BenchFile) -> Result<BenchSummary, BenchError> {
    let tables = Tables::of(&file);
    let mut missed: Vec<(String, Miss)> = file
        .cases
        .iter()
        .flat_map(|c| {
            c.methods.iter().flat_map(move |m| {
                m.missed
                    .iter()
                    .map(move |x| (format!("{}/{}", c.id, m.method), x.clone()))
            })
        })
        .collect();
    // Pooled bounds are checked only on the whole suite: a shard holds part of the frames.
    if file.shard.is_none() {
        for (method, spec) in &file.suite.expect {
            if let Some(t) = tables.methods.iter().find(|t| t.method == *method) {
                let observed = Observed {
                    sr5: t.all.sr5(),
                    sr10: t.all.sr10(),
                    filtered_sr5: (t.filtered.frames > 0).then(|| t.filtered.sr5()),
                    ate_mean_mm: t.all.mean_mm(),
                    ate_rmse_mm: t.all.rmse_mm(),
                    reinit_count: t.reinit_count,
                    recovery_frames: t.recovery_frames.clone(),
                };
                for m in spec.check(&observed) {
                    missed.push((format!("suite/{method}"), m));
                }
            }
        }
    }
    let json = serde_json::to_string_pretty(&file).unwrap_or_default() + "\n";
    write_atomic(&out_dir.join("bench.json"), json.as_bytes())?;
    write_atomic(&out_dir.join("table.md"), tables.markdown(&file).as_bytes())?;
    let table_json = serde_json::to_string_pretty(&tables.json(&file)).unwrap_or_default() + "\n";
    write_atomic(&out_dir.join("table.json"), table_json.as_bytes())?;
    write_atomic(
        &out_dir.join("junit.xml"),
        report::junit(&file, &missed).as_bytes(),
    )?;
    report::plots_and_html(out_dir, &file, &tables).map_err(|e| BenchError::Output {
        reason: format!("cannot write the report: {e}"),
        path: out_dir.to_path_buf(),
    })?;
    Ok(BenchSummary {
        file,
        tables,
        missed,
    })
}

/// Joins the folders written by `bench --shard i/N` (every i once, same suite and version) into
/// `out_dir`: the case folders are copied and the tables, report and `bench.json` made anew,
/// as the unsharded bench writes them. `out_dir` must not exist or be empty (see
/// [`merge_with`] for `--force`).
pub fn merge(shards: &[PathBuf], out_dir: &Path) -> Result<BenchSummary, BenchError> {
    merge_with(shards, out_dir, false)
}

/// [`merge`], with `force` letting `out_dir` be a non-empty folder: the merge's files
/// (`bench.json`, the tables, the report, `cases/`) replace those of the same name there, as
/// `bench --force` writes over an earlier bench. Everything is checked and built in a hidden
/// folder beside `out_dir` and moved into place at the end, so on error nothing of the merge is
/// left.
pub fn merge_with(
    shards: &[PathBuf],
    out_dir: &Path,
    force: bool,
) -> Result<BenchSummary, BenchError> {
    if shards.is_empty() {
        return Err(BenchError::Merge("no shard folders given".to_owned()));
    }
    check_out_dir(out_dir, force, "the bench's files", |reason, path| {
        BenchError::Output { reason, path }
    })?;
    let mut files = Vec::with_capacity(shards.len());
    for dir in shards {
        files.push((dir.clone(), load_shard(dir)?));
    }
    let (_, first) = &files[0];
    let mut seen = std::collections::BTreeMap::new();
    for (dir, f) in &files {
        if f.schema != BENCH_SCHEMA || f.bronchosim_version != first.bronchosim_version {
            return Err(BenchError::Merge(format!(
                "{}: written by bronchosim {} (schema {}), the others by {} (schema {})",
                dir.display(),
                f.bronchosim_version,
                f.schema,
                first.bronchosim_version,
                first.schema
            )));
        }
        if f.suite != first.suite {
            return Err(BenchError::Merge(format!(
                "{}: a different suite ({}) than {}",
                dir.display(),
                f.suite.name,
                first.suite.name
            )));
        }
        let shard: Shard = f
            .shard
            .as_deref()
            .ok_or_else(|| {
                BenchError::Merge(format!("{}: not a shard (already whole)", dir.display()))
            })?
            .parse()?;
        if let Some(other) = seen.insert(shard.index, (shard.count, dir.clone())) {
            return Err(BenchError::Merge(format!(
                "shard {} given twice: {} and {}",
                shard,
                other.1.display(),
                dir.display()
            )));
        }
    }
    let count = seen.values().next().map_or(0, |(c, _)| *c);
    if seen.values().any(|(c, _)| *c != count) || seen.len() != count as usize {
        let have: Vec<String> = seen.iter().map(|(i, (c, _))| format!("{i}/{c}")).collect();
        return Err(BenchError::Merge(format!(
            "shards {} do not make a whole: need every i/{count} once",
            have.join(", ")
        )));
    }
    let mut cases: Vec<CaseResult> = files.iter().flat_map(|(_, f)| f.cases.clone()).collect();
    cases.sort_by_key(|c| c.index);
    if cases.len() != first.suite.cases.len() {
        return Err(BenchError::Merge(format!(
            "the shards hold {} of the suite's {} cases",
            cases.len(),
            first.suite.cases.len()
        )));
    }
    // Every case folder a shard's bench.json lists must be there before anything is written.
    for (dir, f) in &files {
        for c in &f.cases {
            let case_dir = dir.join("cases").join(&c.id);
            if !case_dir.is_dir() {
                return Err(BenchError::Merge(format!(
                    "shard {}: its bench.json lists case `{}` but the case folder is missing \
                     (re-run that shard): {}",
                    dir.display(),
                    c.id,
                    case_dir.display()
                )));
            }
        }
    }
    let merged = BenchFile {
        shard: None,
        cases,
        ..first.clone()
    };
    let staging = Staging::beside(out_dir)?;
    let result = (|| {
        for (dir, f) in &files {
            for c in &f.cases {
                copy_tree(
                    &dir.join("cases").join(&c.id),
                    &staging.dir.join("cases").join(&c.id),
                )?;
            }
        }
        let summary = finish(&staging.dir, merged)?;
        staging.move_into(out_dir)?;
        Ok(summary)
    })();
    if result.is_err() {
        staging.remove();
    }
    result
}

/// The `bench.json` of the bench shard folder `dir`; a folder without one is named as not a
/// bench shard (with what it is instead, where that is clear).
fn load_shard(dir: &Path) -> Result<BenchFile, BenchError> {
    let path = dir.join("bench.json");
    if !path.is_file() {
        let what = if !dir.exists() {
            "no such folder".to_owned()
        } else if !dir.is_dir() {
            "a file, not a folder".to_owned()
        } else if dir.join(bronchosim::dataset::MANIFEST).is_file() {
            "no bench.json; it holds a manifest.json: join dataset shards with `bronchosim \
             merge`"
                .to_owned()
        } else {
            "no bench.json".to_owned()
        };
        return Err(BenchError::Merge(format!(
            "not a bench shard: {} ({what})",
            dir.display()
        )));
    }
    let text = fs::read_to_string(&path).map_err(|source| DatasetError::Io {
        action: "read",
        source,
        path: path.clone(),
    })?;
    serde_json::from_str(&text)
        .map_err(|e| BenchError::Merge(format!("{}: not a bench.json ({e})", path.display())))
}

/// A hidden folder beside the output folder that a merge is built in, and the outermost folder
/// created for the output's parent (removed with it on error, so nothing is left).
struct Staging {
    /// The hidden folder.
    dir: PathBuf,
    /// The outermost missing ancestor of the output folder's parent, created for it.
    created: Option<PathBuf>,
}

impl Staging {
    /// Creates the hidden folder `.NAME.bench-merge-PID` beside `out_dir`.
    fn beside(out_dir: &Path) -> Result<Staging, BenchError> {
        let io = bronchosim::dataset::io_err;
        let (parent, created) = bronchosim::dataset::parent_and_first_missing(out_dir);
        let name = out_dir
            .file_name()
            .map_or_else(|| "bench".to_owned(), |n| n.to_string_lossy().into_owned());
        let dir = parent.join(format!(".{name}.bench-merge-{}", std::process::id()));
        let staging = Staging { dir, created };
        let made = (|| {
            if staging.dir.exists() {
                fs::remove_dir_all(&staging.dir).map_err(io("remove", &staging.dir))?;
            }
            fs::create_dir_all(&staging.dir).map_err(io("create folder", &staging.dir))
        })();
        if let Err(e) = made {
            staging.remove();
            return Err(e.into());
        }
        Ok(staging)
    }

    /// Moves the built files into `out_dir`: the whole folder when `out_dir` is missing or
    /// empty, else entry by entry, each replacing the entry of the same name.
    fn move_into(&self, out_dir: &Path) -> Result<(), BenchError> {
        let io = bronchosim::dataset::io_err;
        let empty = fs::read_dir(out_dir).is_ok_and(|mut r| r.next().is_none());
        if empty {
            fs::remove_dir(out_dir).map_err(io("replace empty folder", out_dir))?;
        }
        if !out_dir.exists() {
            fs::rename(&self.dir, out_dir).map_err(io("rename", out_dir))?;
            return Ok(());
        }
        for entry in fs::read_dir(&self.dir).map_err(io("list", &self.dir))? {
            let entry = entry.map_err(io("list", &self.dir))?;
            let target = out_dir.join(entry.file_name());
            if target.is_dir() && !target.is_symlink() {
                fs::remove_dir_all(&target).map_err(io("replace", &target))?;
            } else if target.symlink_metadata().is_ok() {
                fs::remove_file(&target).map_err(io("replace", &target))?;
            }
            fs::rename(entry.path(), &target).map_err(io("rename", &target))?;
        }
        fs::remove_dir(&self.dir).map_err(io("remove", &self.dir))?;
        Ok(())
    }

    /// Removes the hidden folder and the folders created for it.
    fn remove(&self) {
        let _ = fs::remove_dir_all(&self.dir);
        if let Some(created) = &self.created {
            let _ = fs::remove_dir_all(created);
        }
    }
}

fn copy_tree(from: &Path, to: &Path) -> Result<(), BenchError> {
    let io = bronchosim::dataset::io_err;
    fs::create_dir_all(to).map_err(io("create folder", to))?;
    for entry in fs::read_dir(from).map_err(io("read folder", from))? {
        let entry = entry.map_err(io("read folder", from))?;
        let path = entry.path();
        let target = to.join(entry.file_name());
        if path.is_dir() {
            copy_tree(&path, &target)?;
        } else {
            let bytes = fs::read(&path).map_err(io("read", &path))?;
            write_atomic(&target, &bytes)?;
        }
    }
    Ok(())
}
