//! The closed-loop run: fly a scenario, render, make cues, track, compare with the truth.
//!
//! Each frame the flight gives the true pose, the simulator renders the frame and its labels,
//! the cue source turns them into what a network would output, and the tracker estimates the
//! pose from the cues and the airway alone (it gets the true pose of the first frame only, as
//! the paper initialises once at the trachea). Frames are simulated in parallel in small
//! batches and tracked in order, so results do not depend on the thread count.
//!
//! Outputs (DESIGN.md): `gt.tum` and `est.tum` (evo reads both: `evo_ape tum gt.tum est.tum`),
//! `errors.csv` (one row per frame), `metrics.json` and the resolved `scenario.toml`.

use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};
use std::time::Instant;

use bronchosim::artifacts::DegradedThresholds;
use bronchosim::dataset::{DatasetError, write_atomic};
use bronchosim::pose::{StampedPose, to_tum};
use bronchosim_tracker::cues::{CueError, CueInput, CueQuality, CueQualitySummary, CueTruth, Cues};
use bronchosim_tracker::metrics::{FrameError, FrameFlags, RunMetrics, frame_errors};
use bronchosim_tracker::{Tracker, TrackerMap, TrackerParams};
use rayon::prelude::*;
use serde::Serialize;

use crate::cues::Clip;
use crate::expect::{ExpectSpec, Miss, Observed};
use crate::output::check_out_dir;
use crate::render::Backend;
use crate::simulate::{PatientWorld, Renderer, SimFrame, SimulateError, simulate_frame_with};
use crate::{Problem, Scenario};

/// Switches that turn the scenario's tracker into an ablation, as the command line gives them.
#[derive(Clone, Debug, Default)]
pub struct RunOptions {
    /// Leave the depth term out.
    pub no_depth: bool,
    /// Leave the landmark term out.
    pub no_landmarks: bool,
    /// Leave the centerline term out.
    pub no_centerline: bool,
    /// Never re-initialise.
    pub no_reinit: bool,
    /// Replace the files of a non-empty output folder.
    pub force: bool,
    /// Folder that relative paths in the scenario (`airway.path`) are relative to.
    pub scenario_dir: PathBuf,
    /// Which patient of a multi-patient scenario to fly (0 for the first; the same airway,
    /// flight and seed as `generate`'s `patient_NNN`).
    pub patient: usize,
}

/// How far a run is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RunProgress {
    /// Building the airway, flight and tracker map.
    Preparing,
    /// Frames tracked.
    Frames {
        /// Frames done.
        done: usize,
        /// Frames in the flight.
        total: usize,
    },
}

/// Why a closed-loop run failed.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The scenario is not allowed.
    #[error("scenario: {0}")]
    Scenario(#[from] Problem),
    /// The patient asked for is not one of the scenario's.
    #[error(
        "patient {patient}: the scenario `{scenario}` has {patients} patient(s); allowed: 0 to {}",
        patients.saturating_sub(1)
    )]
    Patient {
        /// The patient asked for.
        patient: usize,
        /// The scenario's `scenario.patients`.
        patients: u32,
        /// The scenario's name.
        scenario: String,
    },
    /// The output folder is not empty and `force` was not given.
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
    /// The tracker or the cue source could not be set up.
    #[error("tracker: {0}")]
    Tracker(String),
    /// A method's tracker settings are not allowed (all three cost terms off, say).
    #[error("method {method}: {message}")]
    Params {
        /// The method's name (`run` for a single run).
        method: String,
        /// The parameter check's message.
        message: String,
    },
    /// An ONNX model output non-finite values on every frame of the flight: it is broken (a
    /// bad export, the wrong input normalisation), not unlucky, and no figure of the run would
    /// mean anything.
    #[error(
        "`{field}`: the model output NaN or infinite values on all {frames} frames, so it is \
         broken (check the export and its input size and normalisation); allowed: a model \
         whose output is finite on at least one frame. Frame 0: {first}"
    )]
    BrokenModel {
        /// The scenario field naming the model (`cues.onnx_depth.model`).
        field: String,
        /// Frames in the flight.
        frames: usize,
        /// The first frame's error, ending with the model file.
        first: String,
    },
    /// Metrics could not be computed.
    #[error("metrics: {0}")]
    Metrics(String),
    /// Writing the outputs failed.
    #[error("{0}")]
    Dataset(#[from] DatasetError),
}

impl RunError {
    /// Whether the error is the user's input: exit code 2.
    pub fn is_bad_input(&self) -> bool {
        match self {
            RunError::Scenario(_)
            | RunError::Patient { .. }
            | RunError::Output { .. }
            | RunError::Params { .. }
            | RunError::BrokenModel { .. } => true,
            RunError::Simulate(e) => e.is_bad_input(),
            _ => false,
        }
    }
}

/// Median and 95th percentile, milliseconds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Timing {
    /// Median.
    pub median: f64,
    /// 95th percentile (nearest rank).
    pub p95: f64,
}

impl Timing {
    /// Median and nearest-rank 95th percentile of the finite values (0 for none).
    pub(crate) fn of(values: &[f64]) -> Timing {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        v.sort_by(f64::total_cmp);
        let rank = |q: f64| -> f64 {
            if v.is_empty() {
                return 0.0;
            }
            let k = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len());
            v[k - 1]
        };
        let median = if v.is_empty() {
            0.0
        } else if v.len() % 2 == 1 {
            v[v.len() / 2]
        } else {
            0.5 * (v[v.len() / 2 - 1] + v[v.len() / 2])
        };
        Timing {
            median,
            p95: rank(0.95),
        }
    }
}

/// Trajectory figures as `metrics.json` writes them (fractions in [0, 1], mm, degrees).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TrajectoryFigures {
    /// Frames counted.
    pub frames: usize,
    /// Mean position error.
    pub ate_mean_mm: f64,
    /// Its standard deviation.
    pub ate_std_mm: f64,
    /// Its RMSE.
    pub ate_rmse_mm: f64,
    /// Share of frames under 5 mm.
    pub sr5: f64,
    /// Share of frames under 10 mm.
    pub sr10: f64,
    /// Mean orientation error.
    pub angle_mean_deg: f64,
}

/// `metrics.json`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RunReport {
    /// The scenario's name.
    pub scenario: String,
    /// Which of the scenario's patients was flown (0 for a one-patient scenario).
    pub patient: usize,
    /// That patient's seed: the scenario's own for a one-patient scenario.
    pub seed: u64,
    /// Method: which terms and whether re-initialisation was on.
    pub method: MethodFigures,
    /// Frames in the flight.
    pub frames: usize,
    /// Mean position error over all frames, mm.
    pub ate_mean_mm: f64,
    /// Standard deviation, mm.
    pub ate_std_mm: f64,
    /// RMSE, mm.
    pub ate_rmse_mm: f64,
    /// SR-5 over all frames.
    pub sr5: f64,
    /// SR-10 over all frames.
    pub sr10: f64,
    /// Mean orientation error, degrees.
    pub angle_mean_deg: f64,
    /// The same over non-degraded frames (`null` when every frame is degraded).
    pub filtered: Option<TrajectoryFigures>,
    /// Degraded frames.
    pub degraded_frames: usize,
    /// Frames the tracker marked failed (no usable cues, or the cost above τ). They hold the
    /// previous estimate and are counted in ATE and SR like every other frame.
    pub failed_frames: usize,
    /// Frames whose cue source returned an error (NaN from a model, say); counted in
    /// `failed_frames` too.
    pub cue_errors: usize,
    /// The first cue error, `frame N: message` (`null` when there was none).
    pub first_cue_error: Option<String>,
    /// Re-initialisations.
    pub reinit_count: usize,
    /// Frames at which it re-initialised.
    pub reinit_frames: Vec<usize>,
    /// Frames from the end of each degradation to the first frame back under 5 mm (`null` =
    /// never recovered).
    pub recovery_frames: Vec<Option<usize>>,
    /// Tracking time per frame, cue generation excluded.
    pub ms_per_frame: Timing,
    /// Cost evaluations per frame.
    pub evaluations_per_frame: Timing,
    /// Cue calibration: AbsRel and F1 on clean frames (the calibration figures) and on all.
    pub cue_quality: CueQualitySummary,
    /// `[expect]` bounds the run missed (empty = passed).
    pub expect_missed: Vec<Miss>,
}

/// The method of a run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MethodFigures {
    /// The method's name (`run` for a single run with the scenario's tracker settings).
    pub name: String,
    /// Depth term on.
    pub depth: bool,
    /// Landmark term on.
    pub landmarks: bool,
    /// Centerline term on.
    pub centerline: bool,
    /// Re-initialisation on.
    pub reinit: bool,
}

/// A finished run: the report, and whether `[expect]` passed.
#[derive(Clone, Debug)]
pub struct RunSummary {
    /// What `metrics.json` holds.
    pub report: RunReport,
    /// The output folder.
    pub out_dir: PathBuf,
    /// The renderer used.
    pub backend: Backend,
    /// The flight and its tracking, for plots.
    pub case: FlownCase,
}

/// Frames simulated at once before they are tracked in order: enough to keep every core busy,
/// few enough to keep memory small.
const BATCH: usize = 16;

/// One frame's time, s, and its cues (`None` when the source failed on it).
type TimedCues = (f64, Option<Cues>);

/// One way of tracking a flight: a name for tables and folders, and the tracker's settings.
#[derive(Clone, Debug)]
pub struct MethodSpec {
    /// Short name (`pansv2`, `no-depth`, or `run` for a single run).
    pub name: String,
    /// The tracker's settings for this method.
    pub params: TrackerParams,
}

/// What happened in one frame of a flight, the same for every method.
#[derive(Clone, Debug)]
pub struct TruthFrame {
    /// The true pose and its time.
    pub pose: StampedPose,
    /// Whether the frame counts as degraded.
    pub degraded: bool,
    /// The true branch's name.
    pub branch: Option<String>,
}

/// One frame as one method tracked it.
#[derive(Clone, Debug)]
pub struct TrackedFrame {
    /// The estimate and its time.
    pub pose: StampedPose,
    /// The branch the estimate lies in.
    pub branch: Option<String>,
    /// The final cost.
    pub cost: f64,
    /// Whether a re-initialisation gave this pose.
    pub reinit: bool,
    /// Whether the tracker marked the frame failed.
    pub failed: bool,
    /// Tracking time, ms (cue generation excluded).
    pub ms: f64,
    /// Cost evaluations.
    pub evaluations: usize,
}

/// A flight tracked by one or more methods from the same frames and the same cues.
#[derive(Clone, Debug)]
pub struct FlownCase {
    /// The scenario's name.
    pub scenario: String,
    /// Which of the scenario's patients was flown.
    pub patient: usize,
    /// That patient's seed (the scenario's seed for a one-patient scenario).
    pub seed: u64,
    /// The truth, one entry per frame.
    pub truth: Vec<TruthFrame>,
    /// Per method (in the order asked for), one entry per frame.
    pub tracks: Vec<(MethodSpec, Vec<TrackedFrame>)>,
    /// Cue calibration over the flight.
    pub cue_quality: CueQualitySummary,
    /// Frames whose cue source failed, and the first failure.
    pub cue_errors: CueErrors,
    /// The airway's centerlines (world mm), for plots.
    pub centerlines_mm: Vec<Vec<[f64; 3]>>,
}

/// The cue source's failures over a flight: every method got the same cues, so they are the
/// flight's, not a method's.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct CueErrors {
    /// Frames whose cues could not be made.
    pub frames: usize,
    /// Of those, frames where a model output NaN or infinite values.
    pub non_finite: usize,
    /// The first failure: its frame, the source's name and the message.
    pub first: Option<(usize, String, String)>,
}

impl CueErrors {
    /// Counts one frame's failure.
    pub(crate) fn add(&mut self, index: usize, e: &CueError) {
        self.frames += 1;
        self.non_finite += usize::from(e.is_non_finite());
        if self.first.is_none() {
            self.first = Some((index, e.source_name().to_owned(), e.to_string()));
        }
    }

    /// The rule of scenarios/README.md ("ONNX cues"): a model whose output is non-finite on
    /// every one of the flight's `frames` is broken, and the run is refused; occasional NaN
    /// frames are failed frames and the run goes on.
    fn check_model(&self, frames: usize) -> Result<(), RunError> {
        let Some((source, first)) = self.broken_model(frames) else {
            return Ok(());
        };
        Err(RunError::BrokenModel {
            field: crate::cues::model_field(source)
                .unwrap_or("cues")
                .to_owned(),
            frames,
            first: first.to_owned(),
        })
    }

    /// The failing source's name and its first message when every one of `frames` failed with
    /// non-finite output: the broken-model rule, shared by `run` and `track`.
    pub(crate) fn broken_model(&self, frames: usize) -> Option<(&str, &str)> {
        let (_, source, first) = self.first.as_ref()?;
        (frames > 0 && self.non_finite == frames).then_some((source, first))
    }

    /// The first failure as `frame N: message`.
    pub(crate) fn first_line(&self) -> Option<String> {
        self.first
            .as_ref()
            .map(|(i, _, message)| format!("frame {i}: {message}"))
    }
}

/// Flies patient `patient` of `scenario` (its airway, flight and seed as `generate` makes
/// them) and tracks it with every method in `methods`: the frames are
/// simulated and the cues made once, then each tracker gets the same cues, so methods differ by
/// their settings alone. Frames are simulated in parallel batches; the methods track each batch
/// in parallel, each in frame order, while the next batch is simulated, so results do not
/// depend on the thread count.
pub fn fly(
    scenario: &Scenario,
    methods: &[MethodSpec],
    scenario_dir: &Path,
    patient: usize,
    progress: &(dyn Fn(RunProgress) + Sync),
) -> Result<FlownCase, RunError> {
    scenario.validate()?;
    let patients = scenario.scenario.patients;
    if patient >= patients as usize {
        return Err(RunError::Patient {
            patient,
            patients,
            scenario: scenario.scenario.name.clone(),
        });
    }
    for m in methods {
        m.params.validate().map_err(|e| RunError::Params {
            method: m.name.clone(),
            message: e.to_string(),
        })?;
    }
    progress(RunProgress::Preparing);
    let world = PatientWorld::build(scenario, patient, scenario_dir)?;
    // Tracking renders on the CPU fast path; the frames themselves on the CPU renderer, so
    // that a run's numbers never depend on the machine having a GPU.
    let (renderer, _, _) = Renderer::new(Backend::Cpu, &world)?;
    let map = TrackerMap::new(&world.airway).map_err(|e| RunError::Tracker(e.to_string()))?;
    let frames = world.flight.frame_count();
    let initial = world
        .flight
        .sample(world.flight.frame_time_s(0))
        .world_from_camera;
    let mut trackers = methods
        .iter()
        .map(|m| Tracker::new(&map, &world.camera, &m.params, initial))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| RunError::Tracker(e.to_string()))?;
    let mut source = crate::cues::cue_source(
        &scenario.cues,
        world.camera.width,
        world.camera.height,
        bronchosim::seed::stable_hash(world.seed, "run.cues", 0),
        world.airway.tree(),
        scenario_dir,
    )?;
    let thresholds = DegradedThresholds::default();
    let (w, h) = (world.camera.width, world.camera.height);
    let needs_rgb = source.needs_rgb();

    let mut quality = CueQuality::new();
    let mut cue_errors = CueErrors::default();
    let mut clip = Clip::new(w, h, source.clip_len());
    let mut truth = Vec::with_capacity(frames);
    let mut tracks: Vec<Vec<TrackedFrame>> = vec![Vec::with_capacity(frames); methods.len()];
    // Batch k + 1 is simulated (and its cues made, in frame order) while the methods track
    // batch k: the cue step runs on one core, and the trackers' loads differ, so either half
    // alone leaves a core idle. Each tracker still sees its frames in order, one at a time.
    let mut starts = (0..frames).step_by(BATCH);
    let mut ready: Vec<TimedCues> = Vec::new();
    loop {
        let next = starts.next();
        let (made, ()) = rayon::join(
            || -> Result<Option<Vec<TimedCues>>, RunError> {
                let Some(start) = next else {
                    return Ok(None);
                };
                let end = (start + BATCH).min(frames);
                let batch: Vec<SimFrame> = (start..end)
                    .into_par_iter()
                    .map(|i| {
                        simulate_frame_with(
                            &world,
                            &renderer,
                            i,
                            &scenario.render,
                            &thresholds,
                            needs_rgb,
                        )
                    })
                    .collect::<Result<_, _>>()?;
                // Cues in frame order: the source keeps state (drifts, persisting swaps).
                let mut batch_cues = Vec::with_capacity(batch.len());
                for mut sim in batch {
                    // The frame moves into the clip: the cue source sees it there, nothing else
                    // needs it.
                    clip.push(std::mem::take(&mut sim.rgb));
                    let frame_truth = CueTruth {
                        depth_mm: &sim.clean.depth_mm,
                        labels: &sim.labels,
                        artifact_mask: &sim.mask,
                        blur_px: sim.blur_px,
                        degraded: sim.degraded,
                    };
                    let views = clip.views();
                    let input = CueInput {
                        index: sim.index,
                        t_s: sim.sample.t_s,
                        clip: &views,
                        truth: Some(frame_truth),
                    };
                    let cues = match source.cues(&input) {
                        Ok(c) => Some(c),
                        Err(e) => {
                            cue_errors.add(sim.index, &e);
                            None
                        }
                    };
                    if let Some(c) = &cues {
                        quality.add_frame(c, &frame_truth, w, h);
                    }
                    truth.push(TruthFrame {
                        pose: StampedPose {
                            t_s: sim.sample.t_s,
                            pose: sim.sample.world_from_camera,
                        },
                        degraded: sim.degraded,
                        branch: world.branch_name(sim.sample.branch),
                    });
                    batch_cues.push((sim.sample.t_s, cues));
                }
                Ok(Some(batch_cues))
            },
            || {
                trackers
                    .par_iter_mut()
                    .zip(tracks.par_iter_mut())
                    .for_each(|(tracker, track)| {
                        for (t_s, cues) in &ready {
                            let started = Instant::now();
                            let estimate = tracker.track(cues.as_ref());
                            let ms = started.elapsed().as_secs_f64() * 1e3;
                            track.push(TrackedFrame {
                                pose: StampedPose {
                                    t_s: *t_s,
                                    pose: estimate.world_from_camera,
                                },
                                branch: world
                                    .airway
                                    .branch_at(estimate.world_from_camera.translation_mm)
                                    .and_then(|b| world.branch_name(b)),
                                cost: estimate.cost,
                                reinit: estimate.reinit,
                                failed: estimate.failed,
                                ms,
                                evaluations: estimate.evaluations,
                            });
                        }
                    });
            },
        );
        if !ready.is_empty() {
            progress(RunProgress::Frames {
                done: tracks.first().map_or(truth.len(), Vec::len),
                total: frames,
            });
        }
        match made? {
            Some(next_cues) => ready = next_cues,
            None => break,
        }
    }
    cue_errors.check_model(frames)?;
    let centerlines_mm = world
        .airway
        .tree()
        .branches
        .iter()
        .map(|b| {
            b.points_mm
                .iter()
                .map(|p| [f64::from(p.x), f64::from(p.y), f64::from(p.z)])
                .collect()
        })
        .collect();
    Ok(FlownCase {
        scenario: scenario.scenario.name.clone(),
        patient,
        seed: world.seed,
        truth,
        tracks: methods.iter().cloned().zip(tracks).collect(),
        cue_quality: quality.summary(),
        cue_errors,
        centerlines_mm,
    })
}

/// The per-frame errors and `metrics.json` of one method of a flown case.
pub fn report(
    case: &FlownCase,
    method: usize,
    expect: &ExpectSpec,
) -> Result<(Vec<FrameError>, RunReport), RunError> {
    let (spec, track) = &case.tracks[method];
    let frames = case.truth.len();
    let gt: Vec<StampedPose> = case.truth.iter().map(|t| t.pose).collect();
    let est: Vec<StampedPose> = track.iter().map(|t| t.pose).collect();
    let errors = frame_errors(&gt, &est);
    if errors.len() != frames {
        return Err(RunError::Metrics(format!(
            "{} of {frames} frames could be paired by time",
            errors.len()
        )));
    }
    let flags: Vec<FrameFlags> = case
        .truth
        .iter()
        .zip(track)
        .map(|(t, r)| FrameFlags {
            degraded: t.degraded,
            reinit: r.reinit,
        })
        .collect();
    let metrics =
        RunMetrics::compute(&errors, &flags).map_err(|e| RunError::Metrics(e.to_string()))?;
    let Some(all) = metrics.unfiltered.as_ref() else {
        return Err(RunError::Metrics("the flight has no frames".to_owned()));
    };
    let figures = |m: &bronchosim_tracker::metrics::TrajectoryMetrics| TrajectoryFigures {
        frames: m.frames,
        ate_mean_mm: m.ate_mean_mm,
        ate_std_mm: m.ate_std_mm,
        ate_rmse_mm: m.ate_rmse_mm,
        sr5: m.sr5,
        sr10: m.sr10,
        angle_mean_deg: m.angle_mean_deg,
    };
    let observed = Observed {
        sr5: all.sr5,
        sr10: all.sr10,
        filtered_sr5: metrics.filtered.as_ref().map(|f| f.sr5),
        ate_mean_mm: all.ate_mean_mm,
        ate_rmse_mm: all.ate_rmse_mm,
        reinit_count: metrics.reinit_count,
        recovery_frames: metrics.recovery_frames.clone(),
    };
    let ms: Vec<f64> = track.iter().map(|t| t.ms).collect();
    let evals: Vec<f64> = track.iter().map(|t| t.evaluations as f64).collect();
    let report = RunReport {
        scenario: case.scenario.clone(),
        patient: case.patient,
        seed: case.seed,
        method: MethodFigures {
            name: spec.name.clone(),
            depth: spec.params.use_depth,
            landmarks: spec.params.use_landmarks,
            centerline: spec.params.use_centerline,
            reinit: spec.params.reinit,
        },
        frames,
        ate_mean_mm: all.ate_mean_mm,
        ate_std_mm: all.ate_std_mm,
        ate_rmse_mm: all.ate_rmse_mm,
        sr5: all.sr5,
        sr10: all.sr10,
        angle_mean_deg: all.angle_mean_deg,
        filtered: metrics.filtered.as_ref().map(figures),
        degraded_frames: case.truth.iter().filter(|t| t.degraded).count(),
        failed_frames: track.iter().filter(|r| r.failed).count(),
        cue_errors: case.cue_errors.frames,
        first_cue_error: case.cue_errors.first_line(),
        reinit_count: metrics.reinit_count,
        reinit_frames: metrics.reinit_frames.clone(),
        recovery_frames: metrics.recovery_frames.clone(),
        ms_per_frame: Timing::of(&ms),
        evaluations_per_frame: Timing::of(&evals),
        cue_quality: case.cue_quality.clone(),
        expect_missed: expect.check(&observed),
    };
    Ok((errors, report))
}

/// Writes one method's `gt.tum`, `est.tum`, `errors.csv` and `metrics.json` into `out_dir`.
pub fn write_method_outputs(
    out_dir: &Path,
    case: &FlownCase,
    method: usize,
    errors: &[FrameError],
    report: &RunReport,
) -> Result<(), RunError> {
    let track = &case.tracks[method].1;
    let mut csv = String::from(
        "index,t,error_mm,angle_deg,degraded,branch_true,branch_est,cost,reinit,failed\n",
    );
    for (i, ((e, t), r)) in errors.iter().zip(&case.truth).zip(track).enumerate() {
        let _ = writeln!(
            csv,
            "{i},{:.6},{:.4},{:.4},{},{},{},{:.6},{},{}",
            e.t_s,
            e.error_mm,
            e.angle_deg,
            u8::from(t.degraded),
            t.branch.as_deref().unwrap_or(""),
            r.branch.as_deref().unwrap_or(""),
            r.cost,
            u8::from(r.reinit),
            u8::from(r.failed),
        );
    }
    fs::create_dir_all(out_dir).map_err(|source| DatasetError::Io {
        action: "create folder",
        source,
        path: out_dir.to_path_buf(),
    })?;
    let gt: Vec<StampedPose> = case.truth.iter().map(|t| t.pose).collect();
    let est: Vec<StampedPose> = track.iter().map(|t| t.pose).collect();
    write_atomic(&out_dir.join("gt.tum"), to_tum(&gt).as_bytes())?;
    write_atomic(&out_dir.join("est.tum"), to_tum(&est).as_bytes())?;
    write_atomic(&out_dir.join("errors.csv"), csv.as_bytes())?;
    let json = serde_json::to_string_pretty(report).unwrap_or_default() + "\n";
    write_atomic(&out_dir.join("metrics.json"), json.as_bytes())?;
    Ok(())
}

/// The tracker settings of a run: the scenario's, with the ablation switches of `options`.
pub fn run_params(scenario: &Scenario, options: &RunOptions) -> TrackerParams {
    let mut params = scenario.tracker.clone();
    params.use_depth &= !options.no_depth;
    params.use_landmarks &= !options.no_landmarks;
    params.use_centerline &= !options.no_centerline;
    params.reinit &= !options.no_reinit;
    params
}

/// Flies `scenario` closed loop and writes its outputs into `out_dir`.
pub fn run(
    scenario: &Scenario,
    out_dir: &Path,
    options: &RunOptions,
    progress: &(dyn Fn(RunProgress) + Sync),
) -> Result<RunSummary, RunError> {
    scenario.validate()?;
    check_out_dir(out_dir, options.force, "the run's files", |reason, path| {
        RunError::Output { reason, path }
    })?;
    let method = MethodSpec {
        name: "run".to_owned(),
        params: run_params(scenario, options),
    };
    let case = fly(
        scenario,
        &[method],
        &options.scenario_dir,
        options.patient,
        progress,
    )?;
    let (errors, report) = report(&case, 0, &scenario.expect)?;
    write_method_outputs(out_dir, &case, 0, &errors, &report)?;
    if let Ok(toml) = scenario.to_toml() {
        write_atomic(&out_dir.join("scenario.toml"), toml.as_bytes())?;
    }
    crate::bench::write_case_plots(
        out_dir,
        &case,
        std::slice::from_ref(&report),
        &case.scenario,
    )
    .map_err(|e| RunError::Metrics(format!("plots: {e}")))?;
    write_atomic(&out_dir.join("junit.xml"), run_junit(&report).as_bytes())?;
    Ok(RunSummary {
        report,
        out_dir: out_dir.to_path_buf(),
        backend: Backend::Cpu,
        case,
    })
}

/// `junit.xml` of a run: one test case, failed once per missed `[expect]` bound.
fn run_junit(report: &RunReport) -> String {
    let mut case = crate::junit::JunitCase::new(
        report.scenario.clone(),
        "bronchosim.run",
        report.ms_per_frame.median * report.frames as f64 / 1e3,
    );
    case.failures = report
        .expect_missed
        .iter()
        .map(|m| crate::junit::JunitFailure {
            message: crate::bench::miss_line(&report.scenario, m),
            detail: format!(
                "SR-5 {:.4}, SR-10 {:.4}, ATE {:.3} mm over {} frames",
                report.sr5, report.sr10, report.ate_mean_mm, report.frames
            ),
        })
        .collect();
    case.properties = vec![
        ("sr5".to_owned(), format!("{:.6}", report.sr5)),
        ("sr10".to_owned(), format!("{:.6}", report.sr10)),
        (
            "ate_mean_mm".to_owned(),
            format!("{:.6}", report.ate_mean_mm),
        ),
    ];
    crate::junit::JunitReport {
        name: format!("bronchosim run {}", report.scenario),
        cases: vec![case],
    }
    .to_xml()
}

#[cfg(test)]
mod tests {
    use super::Timing;

    #[test]
    fn timing_uses_the_median_and_nearest_rank_p95() {
        let t = Timing::of(&[5.0, 1.0, 3.0, 2.0, 4.0]);
        assert_eq!((t.median, t.p95), (3.0, 5.0));
        // Non-finite samples (a frame that was never timed) are left out.
        let t = Timing::of(&[5.0, 1.0, f64::NAN, 3.0, 2.0, f64::INFINITY, 4.0]);
        assert_eq!((t.median, t.p95), (3.0, 5.0));
        let values: Vec<f64> = (1..=100).map(f64::from).collect();
        let t = Timing::of(&values);
        assert_eq!((t.median, t.p95), (50.5, 95.0));
        assert_eq!(Timing::of(&[]).median, 0.0);
    }
}
