//! The training-set generator: a scenario in, a dataset folder out (DESIGN.md, "File formats").
//!
//! Per patient: grow (or load) the airway, plan the flight, resolve the artifact timeline; per
//! frame: render the clean view with every channel, render the sub-frames of the exposure and
//! average them (motion blur that agrees with the poses), apply the artifacts, compute the
//! ground-truth labels, and write every file atomically, the frame's resume record last. When
//! every frame is there, `frames.jsonl`, `poses.tum` and finally `manifest.json` are written.
//!
//! Frames are rendered in parallel, each from its own seeded streams, so the bytes do not depend
//! on the thread count; an interrupted job is finished by running it again with `resume`, which
//! skips the frames whose record exists and whose files still have the sizes and hashes the
//! record lists (a frame damaged or removed since is made again), and gives the same bytes as an
//! uninterrupted run.

use std::collections::BTreeSet;
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use bronchosim::artifacts::{ArtifactKind, DegradedThresholds};
use bronchosim::dataset::{
    self, Conventions, DATASET_SCHEMA, DatasetError, FRAME_DIRS, FileEntry, FrameRecord,
    LandmarkRecord, MANIFEST, Manifest, PARTIAL_DIR, Seeds, Shard, frame_file, hash_file,
    patient_dir, sha256_hex, write_atomic,
};
use bronchosim::images::{self, ImageError};
use bronchosim::pose::{StampedPose, to_tum};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::output::{DepthFormat, NormalsFormat, OutputFile};
use crate::render::{Backend, Channel};
use crate::simulate::{
    PatientWorld, Renderer, SimulateError, StageTimes, patient_seed, simulate_frame,
};
use crate::{Problem, Scenario};

/// How to run a generation job besides what the scenario says.
#[derive(Clone, Debug)]
pub struct GenerateOptions {
    /// Which part of the job this run does.
    pub shard: Shard,
    /// Finish an interrupted job in the output folder instead of refusing it.
    pub resume: bool,
    /// Replace the dataset files of a non-empty output folder.
    pub force: bool,
    /// Renderer, overriding `[render] backend`.
    pub backend: Option<Backend>,
    /// Folder that relative paths in the scenario (`airway.path`) are relative to.
    pub scenario_dir: PathBuf,
}

impl Default for GenerateOptions {
    fn default() -> Self {
        Self {
            shard: Shard::WHOLE,
            resume: false,
            force: false,
            backend: None,
            scenario_dir: PathBuf::from("."),
        }
    }
}

/// How far a job is, for progress bars.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Progress {
    /// Building patient `patient`'s airway and flight (meshing takes seconds).
    Preparing {
        /// The patient, from 0.
        patient: usize,
    },
    /// Frames done of this run's frames, across patients (resumed frames count as done).
    Frames {
        /// Frames written.
        done: usize,
        /// Frames this run (shard) writes.
        total: usize,
    },
    /// Writing `frames.jsonl`, `poses.tum` and the manifest.
    Finishing,
}

/// What a finished job did.
#[derive(Clone, Debug)]
pub struct GenerateSummary {
    /// The dataset folder.
    pub dataset_dir: PathBuf,
    /// Frames of this run's shard.
    pub frames: usize,
    /// Frames found already written (resume).
    pub resumed_frames: usize,
    /// Frames with the degraded flag.
    pub degraded_frames: usize,
    /// The renderer that drew the frames.
    pub backend: Backend,
    /// Why the GPU backend was not used, when it was asked for and fell back to the CPU.
    pub fallback: Option<String>,
    /// The manifest written.
    pub manifest: Manifest,
    /// CPU time per stage, summed over the frames this run made (not the resumed ones).
    pub times: StageTimes,
    /// Wall-clock seconds of the frame loops alone: rendering, artifacts, encoding and writing
    /// the frames, without building the airways or writing the shared files and the manifest.
    /// New frames over this is the pipeline's steady rate, which a long dataset approaches.
    pub frames_s: f64,
}

/// Why a generation job failed. [`GenerateError::is_bad_input`] separates the user's mistakes
/// (exit 2) from failures of the job (exit 1).
#[derive(Debug, thiserror::Error)]
pub enum GenerateError {
    /// The scenario is not allowed.
    #[error("scenario: {0}")]
    Scenario(#[from] Problem),
    /// The output folder is not empty and neither `--force` nor `--resume` says what to do.
    #[error("{reason}: {path}")]
    Output {
        /// What is there and which flag to pass.
        reason: String,
        /// The folder.
        path: PathBuf,
    },
    /// The world could not be built or a frame not simulated.
    #[error("{0}")]
    Simulate(#[from] SimulateError),
    /// Patient `patient`'s world could not be built (a multi-patient job: each patient has its
    /// own airway and flight, so a route may fit one patient and not the next).
    #[error("patient {patient} (seed {seed}): {source}")]
    Patient {
        /// The patient, from 0.
        patient: usize,
        /// Its derived seed.
        seed: u64,
        /// What went wrong.
        source: SimulateError,
    },
    /// An image could not be encoded.
    #[error("image: {0}")]
    Image(#[from] ImageError),
    /// Writing or reading the dataset failed.
    #[error("{0}")]
    Dataset(#[from] DatasetError),
}

impl GenerateError {
    /// Whether the error is the user's input (scenario, airway folder, flags): exit code 2.
    pub fn is_bad_input(&self) -> bool {
        match self {
            GenerateError::Scenario(_) | GenerateError::Output { .. } => true,
            GenerateError::Simulate(e) | GenerateError::Patient { source: e, .. } => {
                e.is_bad_input()
            }
            GenerateError::Image(_) | GenerateError::Dataset(_) => false,
        }
    }

    /// The scenario field (dotted from the top of the file, e.g. `flight.start_mm`) of an
    /// error found when a patient's flight was planned against its airway, so that the caller
    /// holding the scenario file can say where it is written.
    pub fn scenario_field(&self) -> Option<String> {
        let (GenerateError::Simulate(SimulateError::Flight(e))
        | GenerateError::Patient {
            source: SimulateError::Flight(e),
            ..
        }) = self
        else {
            return None;
        };
        e.field().map(|f| {
            if f == "fps" {
                "camera.fps".to_owned()
            } else {
                format!("flight.{f}")
            }
        })
    }
}

/// The frames of one patient this shard owns.
fn owned_frames(
    frames: usize,
    patients: u32,
    patient: usize,
    shard: Shard,
    chunk: u32,
) -> Vec<usize> {
    if patients > 1 {
        if shard.owns(patient) {
            (0..frames).collect()
        } else {
            Vec::new()
        }
    } else {
        (0..frames)
            .filter(|i| shard.owns(i / chunk.max(1) as usize))
            .collect()
    }
}

/// What the resume folder says the job is; a resumed run must be the same job.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct Job {
    schema: u32,
    bronchosim_version: String,
    scenario: serde_json::Value,
    shard: Shard,
    backend: Backend,
}

/// A frame ready to write: its files (path inside the dataset, bytes), its record, its times.
type EncodedFrame = (Vec<(String, Vec<u8>)>, FrameRecord, StageTimes);

/// Per-frame outputs of the scenario, and their encodings.
struct FrameWriter<'a> {
    scenario: &'a Scenario,
    prefix: String,
    thresholds: DegradedThresholds,
}

impl FrameWriter<'_> {
    fn path(&self, rel: &str) -> String {
        format!("{}{rel}", self.prefix)
    }

    fn wants(&self, channel: Channel) -> bool {
        self.scenario.render.channels.contains(&channel)
    }

    /// Simulates and encodes frame `index`: its files and its record.
    fn frame(
        &self,
        world: &PatientWorld,
        renderer: &Renderer,
        index: usize,
    ) -> Result<EncodedFrame, GenerateError> {
        let render = &self.scenario.render;
        let sim = simulate_frame(world, renderer, index, render, &self.thresholds)?;
        let record = FrameRecord {
            index,
            t: sim.sample.t_s,
            branch: world.branch_name(sim.sample.branch),
            degraded: sim.degraded,
            artifacts: sim.kinds.iter().map(|k| k.as_str().to_owned()).collect(),
            blur_px: sim.blur_px,
            wall_contact: sim.sample.wall_contact,
            landmarks: sim
                .labels
                .landmarks
                .iter()
                .map(|l| LandmarkRecord {
                    branch: l.branch.clone(),
                    visible: l.visible,
                    u: l.u,
                    v: l.v,
                })
                .collect(),
        };
        let clock = std::time::Instant::now();
        let clean = &sim.clean;
        let degraded_rgb = &sim.rgb;
        let mask = &sim.mask;
        let (w, h) = (clean.width, clean.height);
        let mut files = Vec::new();
        if self.wants(Channel::Rgb) {
            files.push((
                self.path(&frame_file("rgb", index, "png")),
                images::encode_rgb_png(degraded_rgb, w, h)?,
            ));
        }
        if self.wants(Channel::Clean) {
            let rgb: Vec<u8> = clean.rgb.iter().flatten().copied().collect();
            files.push((
                self.path(&frame_file("clean", index, "png")),
                images::encode_rgb_png(&rgb, w, h)?,
            ));
        }
        if self.wants(Channel::Depth) {
            let bytes = match self.scenario.output.depth_format {
                DepthFormat::Exr => images::encode_depth_exr(&clean.depth_mm, w, h)?,
                DepthFormat::Png16 => images::encode_depth_png16(&clean.depth_mm, w, h)?,
            };
            let ext = match self.scenario.output.depth_format {
                DepthFormat::Exr => "exr",
                DepthFormat::Png16 => "png",
            };
            files.push((self.path(&frame_file("depth", index, ext)), bytes));
        }
        if self.wants(Channel::Normals) {
            let (bytes, ext) = match self.scenario.output.normals_format {
                NormalsFormat::Exr => (
                    images::encode_normals_exr(&clean.normals_camera, w, h)?,
                    "exr",
                ),
                NormalsFormat::Png => (
                    images::encode_normals_png(&clean.normals_camera, w, h)?,
                    "png",
                ),
            };
            files.push((self.path(&frame_file("normals", index, ext)), bytes));
        }
        if self.wants(Channel::Ids) {
            files.push((
                self.path(&frame_file("ids", index, "png")),
                images::encode_gray16_png("branch_ids", &clean.branch_ids, w, h)?,
            ));
        }
        if self.wants(Channel::Masks) {
            files.push((
                self.path(&frame_file("masks", index, "png")),
                images::encode_gray16_png("masks", mask, w, h)?,
            ));
        }
        let mut times = sim.times;
        times.encode_ms = clock.elapsed().as_secs_f64() * 1e3;
        Ok((files, record, times))
    }
}

fn record_path(partial: &Path, patient: usize, index: usize) -> PathBuf {
    partial
        .join("records")
        .join(format!("{patient:03}"))
        .join(format!("{index:06}.json"))
}

/// What the resume folder keeps of a finished frame, written after its files: its
/// `frames.jsonl` line, and the size and hash of every file it wrote. A later `--resume` keeps
/// the frame only while those files are still exactly these bytes, so a frame damaged, truncated
/// or removed after it was written is made again rather than vouched for in the manifest.
#[derive(Debug, Serialize, Deserialize)]
struct ResumeRecord {
    /// The frame's line of `frames.jsonl`, newline included.
    line: String,
    /// The frame's files, paths relative to the dataset folder.
    files: Vec<FileEntry>,
}

impl ResumeRecord {
    fn new(record: &FrameRecord, files: &[(String, Vec<u8>)]) -> ResumeRecord {
        ResumeRecord {
            line: record.to_line(),
            files: files
                .iter()
                .map(|(path, bytes)| FileEntry {
                    path: path.clone(),
                    size: bytes.len() as u64,
                    sha256: sha256_hex(bytes),
                })
                .collect(),
        }
    }

    /// The record at `path`, if it is readable.
    fn read(path: &Path) -> Result<ResumeRecord, DatasetError> {
        let text = fs::read_to_string(path).map_err(|source| DatasetError::Io {
            action: "read",
            source,
            path: path.to_path_buf(),
        })?;
        serde_json::from_str(&text).map_err(|e| DatasetError::Corrupt {
            what: format!("unreadable frame record ({e})"),
            path: path.to_path_buf(),
        })
    }

    /// Whether every file of the frame is in `dataset_dir` with the recorded size and hash.
    fn files_intact(&self, dataset_dir: &Path) -> bool {
        self.files.iter().all(|entry| {
            hash_file(&dataset_dir.join(&entry.path))
                .is_ok_and(|(size, sha256)| size == entry.size && sha256 == entry.sha256)
        })
    }
}

/// Whether frame `index` of `patient` was finished by an earlier run and is still intact: its
/// record is readable and its files are the bytes it lists. Anything else (no record, a record
/// cut short by a kill or damaged since, a frame file changed or missing) means the frame must
/// be made (again).
fn frame_intact(dataset_dir: &Path, partial: &Path, patient: usize, index: usize) -> bool {
    ResumeRecord::read(&record_path(partial, patient, index))
        .is_ok_and(|record| record.files_intact(dataset_dir))
}

/// Files and folders a dataset consists of at its top level: what `force` may remove.
fn is_dataset_entry(name: &str) -> bool {
    name == MANIFEST
        || name == PARTIAL_DIR
        || FRAME_DIRS.contains(&name)
        || matches!(
            name,
            "airway.glb"
                | "airway.json"
                | "airway.ply"
                | "camera.json"
                | "poses.tum"
                | "frames.jsonl"
        )
        || name.starts_with("patient_")
}

/// What a job finds in its output folder.
enum Start {
    /// Nothing of this job: start from the first frame.
    Fresh,
    /// An interrupted run of this job: go on from where it stopped.
    Resume,
    /// A finished run of this job (`--resume` after the end): nothing to do.
    Complete(Box<Manifest>),
}

/// Decides what to do with the output folder before anything is written: start fresh, resume,
/// or refuse.
fn prepare_output(
    dir: &Path,
    job: &Job,
    options: &GenerateOptions,
) -> Result<Start, GenerateError> {
    if dir.is_file() {
        return Err(GenerateError::Output {
            reason: "--out must be a folder, but a file is there".to_owned(),
            path: dir.to_path_buf(),
        });
    }
    let entries: Vec<String> = match fs::read_dir(dir) {
        Ok(read) => read
            .filter_map(Result::ok)
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect(),
        Err(_) => Vec::new(),
    };
    if entries.is_empty() {
        return Ok(Start::Fresh);
    }
    let partial = dir.join(PARTIAL_DIR);
    if options.resume {
        let job_path = partial.join("job.json");
        let Ok(text) = fs::read_to_string(&job_path) else {
            if let Ok(done) = Manifest::load(dir)
                && done.scenario == job.scenario
                && done.shard.unwrap_or(Shard::WHOLE) == job.shard
            {
                return Ok(Start::Complete(Box::new(done)));
            }
            return Err(GenerateError::Output {
                reason: if dir.join(MANIFEST).exists() {
                    "--resume: this folder holds a finished dataset of another scenario or shard \
                     (pass --force to replace it)"
                        .to_owned()
                } else {
                    "--resume: no interrupted bronchosim job in this folder".to_owned()
                },
                path: dir.to_path_buf(),
            });
        };
        let old: Job = serde_json::from_str(&text).map_err(|e| GenerateError::Output {
            reason: format!("--resume: the job file is unreadable ({e})"),
            path: job_path.clone(),
        })?;
        if old != *job {
            return Err(GenerateError::Output {
                reason:
                    "--resume: the interrupted job in this folder has another scenario, shard, \
                         backend or bronchosim version (pass --force to start over)"
                        .to_owned(),
                path: dir.to_path_buf(),
            });
        }
        return Ok(Start::Resume);
    }
    if !options.force {
        let hint = if partial.exists() {
            "output folder holds an interrupted job: pass --resume to finish it or --force to start over"
        } else {
            "output folder is not empty (pass --force to replace its dataset files)"
        };
        return Err(GenerateError::Output {
            reason: hint.to_owned(),
            path: dir.to_path_buf(),
        });
    }
    for name in entries.iter().filter(|n| is_dataset_entry(n)) {
        let path = dir.join(name);
        let removed = if path.is_dir() {
            fs::remove_dir_all(&path)
        } else {
            fs::remove_file(&path)
        };
        removed.map_err(|source| DatasetError::Io {
            action: "remove",
            source,
            path: path.clone(),
        })?;
    }
    Ok(Start::Fresh)
}

/// Runs a generation job: writes the scenario's dataset (this shard of it) into `out_dir`
/// (or `[output] subdir` inside it). Bad input (scenario, airway folder, route, a non-empty
/// folder without `force`/`resume`) is reported before anything is written.
pub fn generate(
    scenario: &Scenario,
    out_dir: &Path,
    options: &GenerateOptions,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<GenerateSummary, GenerateError> {
    scenario.validate()?;
    let dataset_dir =
        scenario
            .output
            .dataset_dir(out_dir)
            .map_err(|reason| GenerateError::Output {
                reason,
                path: out_dir.to_path_buf(),
            })?;
    let scenario_json = serde_json::to_value(scenario).map_err(|e| Problem::WrongType {
        field: "scenario".to_owned(),
        message: format!("the resolved scenario cannot be written as JSON ({e})"),
    })?;
    let asked = options.backend.unwrap_or(scenario.render.backend);
    let job = Job {
        schema: DATASET_SCHEMA,
        bronchosim_version: env!("CARGO_PKG_VERSION").to_owned(),
        scenario: scenario_json.clone(),
        shard: options.shard,
        backend: asked,
    };
    let patients = scenario.scenario.patients;
    let owned_patients: Vec<usize> = (0..patients as usize)
        .filter(|&p| patients == 1 || options.shard.owns(p))
        .collect();

    // Build the first patient before touching the folder, so that a route this airway lacks is
    // reported with nothing written.
    let first = match owned_patients.first() {
        Some(&p) => {
            progress(Progress::Preparing { patient: p });
            Some(build_patient(scenario, p, &options.scenario_dir)?)
        }
        None => None,
    };
    let resuming = match prepare_output(&dataset_dir, &job, options)? {
        Start::Fresh => false,
        Start::Resume => true,
        Start::Complete(manifest) => {
            // A finished dataset is only vouched for while it is the bytes its manifest lists.
            manifest
                .verify(&dataset_dir)
                .map_err(|e| GenerateError::Output {
                    reason: format!(
                        "--resume: the finished dataset in this folder is damaged ({e}); pass \
                         --force to make it again"
                    ),
                    path: dataset_dir.clone(),
                })?;
            let frames: usize = (0..patients as usize)
                .map(|p| {
                    owned_frames(
                        manifest.frames.get(p).copied().flatten().unwrap_or(0),
                        patients,
                        p,
                        options.shard,
                        scenario.output.shard_chunk_frames,
                    )
                    .len()
                })
                .sum();
            return Ok(GenerateSummary {
                dataset_dir,
                frames,
                resumed_frames: frames,
                degraded_frames: 0,
                backend: asked,
                fallback: None,
                manifest: *manifest,
                times: StageTimes::default(),
                frames_s: 0.0,
            });
        }
    };
    let created = !dataset_dir.exists();
    let result = write_dataset(Plan {
        scenario,
        options,
        progress,
        dataset_dir: dataset_dir.clone(),
        resuming,
        job,
        first,
        owned_patients,
        scenario_json,
        asked,
    });
    if let Err(e) = &result
        && e.is_bad_input()
        && !resuming
    {
        // A fresh start found the folder empty of this job's files (or `force` cleared them),
        // so every dataset entry in it now is this run's: bad input found after the first
        // patient (a route that fits one patient's airway and not the next) leaves nothing.
        remove_dataset_entries(&dataset_dir, created);
    }
    result
}

/// What [`generate`] has settled before it writes: the job, the folder, the first world.
struct Plan<'a> {
    scenario: &'a Scenario,
    options: &'a GenerateOptions,
    progress: &'a (dyn Fn(Progress) + Sync),
    dataset_dir: PathBuf,
    resuming: bool,
    job: Job,
    first: Option<PatientWorld>,
    owned_patients: Vec<usize>,
    scenario_json: serde_json::Value,
    asked: Backend,
}

/// Removes the dataset files and folders of `dir` (and `dir` itself when this run created it
/// and nothing else is left), after a run that failed on bad input. Best effort: the error being
/// reported matters more than a file that cannot be removed.
fn remove_dataset_entries(dir: &Path, created: bool) {
    if let Ok(read) = fs::read_dir(dir) {
        for entry in read.filter_map(Result::ok) {
            if is_dataset_entry(&entry.file_name().to_string_lossy()) {
                let path = entry.path();
                let _ = if path.is_dir() {
                    fs::remove_dir_all(&path)
                } else {
                    fs::remove_file(&path)
                };
            }
        }
    }
    if created {
        // Fails (and keeps the folder) when anything else is in it.
        let _ = fs::remove_dir(dir);
    }
}

/// Writes the frames of every owned patient, then `frames.jsonl`, `poses.tum` and the manifest.
fn write_dataset(plan: Plan<'_>) -> Result<GenerateSummary, GenerateError> {
    let Plan {
        scenario,
        options,
        progress,
        dataset_dir,
        resuming,
        job,
        mut first,
        owned_patients,
        scenario_json,
        asked,
    } = plan;
    let patients = scenario.scenario.patients;
    let partial = dataset_dir.join(PARTIAL_DIR);
    if !resuming {
        let text = serde_json::to_string_pretty(&job).unwrap_or_default() + "\n";
        write_atomic(&partial.join("job.json"), text.as_bytes())?;
    }

    let thresholds = DegradedThresholds::default();
    let mut frames_per_patient: Vec<Option<usize>> = vec![None; patients as usize];
    let mut total_frames = 0;
    let mut resumed = 0;
    let mut degraded = 0;
    let mut used_backend = asked;
    let mut fallback = None;
    let done = AtomicUsize::new(0);
    let mut times = StageTimes::default();
    let mut frames_s = 0.0;
    for &p in &owned_patients {
        let world = match first.take() {
            Some(w) => w,
            None => {
                progress(Progress::Preparing { patient: p });
                build_patient(scenario, p, &options.scenario_dir)?
            }
        };
        let prefix = if patients > 1 {
            format!("{}/", patient_dir(p))
        } else {
            String::new()
        };
        let frame_count = world.flight.frame_count();
        frames_per_patient[p] = Some(frame_count);
        let frames = owned_frames(
            frame_count,
            patients,
            p,
            options.shard,
            scenario.output.shard_chunk_frames,
        );
        total_frames += frames.len();
        write_shared_files(scenario, &world, &dataset_dir, &prefix)?;

        let todo: Vec<usize> = if resuming {
            frames
                .par_iter()
                .copied()
                .filter(|&i| !frame_intact(&dataset_dir, &partial, p, i))
                .collect()
        } else {
            frames.clone()
        };
        let skipped = frames.len() - todo.len();
        resumed += skipped;
        done.fetch_add(skipped, Ordering::Relaxed);
        let (renderer, backend, why) = Renderer::new(asked, &world)?;
        used_backend = backend;
        if why.is_some() {
            fallback = why;
        }
        let writer = FrameWriter {
            scenario,
            prefix: prefix.clone(),
            thresholds,
        };
        let total_now = total_frames;
        let frames_clock = std::time::Instant::now();
        let patient_times: Vec<StageTimes> = todo
            .par_iter()
            .map(|&i| -> Result<StageTimes, GenerateError> {
                let (files, record, mut t) = writer.frame(&world, &renderer, i)?;
                let clock = std::time::Instant::now();
                for (rel, bytes) in &files {
                    write_atomic(&dataset_dir.join(rel), bytes)?;
                }
                let resume = ResumeRecord::new(&record, &files);
                let text = serde_json::to_string(&resume).map_err(|e| DatasetError::Corrupt {
                    what: format!("the frame record cannot be written as JSON ({e})"),
                    path: record_path(&partial, p, i),
                })?;
                write_atomic(&record_path(&partial, p, i), text.as_bytes())?;
                t.write_ms = clock.elapsed().as_secs_f64() * 1e3;
                let n = done.fetch_add(1, Ordering::Relaxed) + 1;
                progress(Progress::Frames {
                    done: n,
                    total: total_now.max(n),
                });
                Ok(t)
            })
            .collect::<Result<_, _>>()?;
        frames_s += frames_clock.elapsed().as_secs_f64();
        for t in &patient_times {
            times.add(t);
        }

        // frames.jsonl: this shard's lines, in frame order, from the records.
        let mut lines = String::new();
        for &i in &frames {
            let path = record_path(&partial, p, i);
            let line = ResumeRecord::read(&path)?.line;
            let record: FrameRecord =
                serde_json::from_str(&line).map_err(|e| DatasetError::Corrupt {
                    what: format!("unreadable frame record ({e})"),
                    path: path.clone(),
                })?;
            degraded += usize::from(record.degraded);
            lines.push_str(&line);
        }
        if scenario.output.files.contains(&OutputFile::Frames) {
            write_atomic(
                &dataset_dir.join(format!("{prefix}frames.jsonl")),
                lines.as_bytes(),
            )?;
        }
    }

    progress(Progress::Finishing);
    let manifest = Manifest {
        schema: DATASET_SCHEMA,
        bronchosim_version: env!("CARGO_PKG_VERSION").to_owned(),
        scenario: scenario_json,
        seeds: Seeds {
            scenario: scenario.scenario.seed,
            patients: (0..patients as usize)
                .map(|p| patient_seed(scenario.scenario.seed, patients, p))
                .collect(),
        },
        shard: (!options.shard.is_whole()).then_some(options.shard),
        frames: frames_per_patient,
        conventions: Conventions::current(&mask_bits()),
        files: dataset::list_files(&dataset_dir)?,
    };
    manifest.save(&dataset_dir)?;
    fs::remove_dir_all(&partial).map_err(|source| DatasetError::Io {
        action: "remove",
        source,
        path: partial.clone(),
    })?;
    Ok(GenerateSummary {
        dataset_dir,
        frames: total_frames,
        resumed_frames: resumed,
        degraded_frames: degraded,
        backend: used_backend,
        fallback,
        manifest,
        times,
        frames_s,
    })
}

/// Patient `patient`'s world; errors name the patient when there are several.
fn build_patient(
    scenario: &Scenario,
    patient: usize,
    scenario_dir: &Path,
) -> Result<PatientWorld, GenerateError> {
    let patients = scenario.scenario.patients;
    PatientWorld::build(scenario, patient, scenario_dir).map_err(|source| {
        if patients > 1 {
            GenerateError::Patient {
                patient,
                seed: patient_seed(scenario.scenario.seed, patients, patient),
                source,
            }
        } else {
            GenerateError::Simulate(source)
        }
    })
}

/// `(name, bit)` of every artifact class, for the manifest's conventions.
pub fn mask_bits() -> Vec<(&'static str, u16)> {
    ArtifactKind::ALL
        .iter()
        .map(|k| (k.as_str(), k.mask_bit()))
        .collect()
}

/// The per-patient files every shard writes in full: airway, camera, poses.
fn write_shared_files(
    scenario: &Scenario,
    world: &PatientWorld,
    dataset_dir: &Path,
    prefix: &str,
) -> Result<(), GenerateError> {
    let files: BTreeSet<OutputFile> = scenario.output.files.iter().copied().collect();
    let dir = dataset_dir.join(prefix.trim_end_matches('/'));
    fs::create_dir_all(&dir).map_err(|source| DatasetError::Io {
        action: "create folder",
        source,
        path: dir.clone(),
    })?;
    let airway_files = [
        (OutputFile::AirwayGlb, "airway.glb"),
        (OutputFile::AirwayJson, "airway.json"),
        (OutputFile::AirwayPly, "airway.ply"),
    ];
    let wanted_airway = airway_files.iter().any(|(f, _)| files.contains(f));
    let missing_airway = airway_files
        .iter()
        .any(|(f, name)| files.contains(f) && !dir.join(name).exists());
    if wanted_airway && missing_airway {
        // `Airway::save` writes all three files (atomically); drop the ones not asked for.
        let tmp = dataset_dir
            .join(PARTIAL_DIR)
            .join(format!("airway-{}", prefix.trim_end_matches('/')));
        world.airway.save(&tmp).map_err(SimulateError::from)?;
        for (file, name) in airway_files {
            let from = tmp.join(name);
            if files.contains(&file) {
                fs::rename(&from, dir.join(name)).map_err(|source| DatasetError::Io {
                    action: "rename",
                    source,
                    path: from.clone(),
                })?;
            }
        }
        let _ = fs::remove_dir_all(&tmp);
    }
    if files.contains(&OutputFile::Camera) {
        write_atomic(
            &dir.join("camera.json"),
            (world.camera.to_json_string() + "\n").as_bytes(),
        )?;
    }
    if files.contains(&OutputFile::Poses) {
        let trajectory: Vec<StampedPose> = (0..world.flight.frame_count())
            .map(|i| {
                let t_s = world.flight.frame_time_s(i);
                StampedPose {
                    t_s,
                    pose: world.flight.sample(t_s).world_from_camera,
                }
            })
            .collect();
        write_atomic(&dir.join("poses.tum"), to_tum(&trajectory).as_bytes())?;
    }
    Ok(())
}
