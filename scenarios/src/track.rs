//! Tracking a recorded video: a folder of PNG/JPEG frames of a real (or generated) bronchoscopy,
//! an airway folder, a calibrated camera and the first frame's pose; cues from any
//! [`CueSource`] (the ONNX models for real video); the PANSv2 tracker; and what a person needs
//! to judge whether it locks on.
//!
//! The job runs in two steps so that every input is checked before anything heavy is loaded
//! and before any output is written:
//! 1. [`Recording::open`] reads `camera.json`, parses the initial pose (`tx ty tz qx qy qz qw`,
//!    unit quaternion), checks the output folder, lists the frames (`*.png`, `*.jpg`, `*.jpeg`,
//!    any case, sorted by file name — zero-pad the numbers: `10.png` sorts before `2.png`),
//!    reads **every** frame's header and refuses a frame that cannot be read or whose size is
//!    not the camera's, reads the optional timestamps file (one frame per line, the first number
//!    of each line is its time in seconds, so a TUM file such as a dataset's `poses.tum` serves;
//!    blank and `#` lines are skipped; times increase strictly; one line per frame), loads the
//!    airway, checks that the initial pose is inside its lumen, and builds the tracker map;
//! 2. [`Recording::track`] decodes the frames in order, keeps the last
//!    [`CueSource::clip_len`] of them as the clip, asks the source for cues, tracks, and renders
//!    an overlay per frame.
//!
//! A cue source error makes a failed frame (the pose is held, as in the closed loop) and is
//! written to the frame's `cue_error` column. A frame whose header was fine but whose pixels
//! cannot be decoded (a truncated file) aborts the job with an error naming the file: a video
//! with a broken frame is a broken input, not a tracking result.
//!
//! Outputs in the output folder (written into a hidden staging folder inside it and moved into
//! place only when every frame is done, so an error leaves no half-written result; with
//! `force` the files of the same names are replaced, others are left alone):
//! - `est.tum`: one `t tx ty tz qx qy qz qw` line per frame, `world_from_camera`, seconds and
//!   mm; `bronchosim eval --gt poses.tum --est est.tum` and `evo_ape tum` read it;
//! - `frames.csv`: one row per frame ([`CSV_HEADER`]): cost, failed and re-initialised flags,
//!   cost evaluations, the voted branch, the branch at the estimate, usable detections, the
//!   unweighted terms and the cue error. Timings are left out so that the same inputs give the
//!   same file; they are in `summary.json`;
//! - `summary.json`: [`TrackSummary`];
//! - `overlays/NNNNNN.png` (one per frame, numbered by position in the sorted list): the
//!   virtual view rendered at the estimate blended half and half with the real frame,
//!   detections as green crosses with name and score (dim dots below the tracker's
//!   `min_landmark_score`), landmarks projected from the estimate as cyan rings with their names,
//!   a line from each detection to the projection of the same branch, and a header with the
//!   frame number, cost, `FAIL` and `REINIT`.

use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};
use std::time::Instant;

use bronchosim::airway::{Airway, AirwayError};
use bronchosim::camera::{Camera, CameraError};
use bronchosim::dataset::{DatasetError, write_atomic};
use bronchosim::images::encode_rgb_png;
use bronchosim::pose::{Pose, StampedPose, to_tum};
use bronchosim::render::{Channels, CpuRenderer, Frame, RenderError};
use bronchosim_tracker::cues::{CueInput, CueSource};
use bronchosim_tracker::{Tracker, TrackerError, TrackerMap, TrackerParams};
use serde::Serialize;

use crate::cues::Clip;
use crate::output::check_out_dir;
use crate::run::{CueErrors, Timing};

mod overlay;
#[cfg(test)]
mod tests;

/// File extensions read as frames (compared without regard to case).
pub const FRAME_EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];
/// The estimated trajectory, TUM format.
pub const EST_FILE: &str = "est.tum";
/// The per-frame table.
pub const FRAMES_CSV: &str = "frames.csv";
/// The run's figures ([`TrackSummary`]).
pub const SUMMARY_FILE: &str = "summary.json";
/// The folder of overlay frames.
pub const OVERLAY_DIR: &str = "overlays";
/// The columns of [`FRAMES_CSV`].
pub const CSV_HEADER: &str = "frame,file,t_s,cost,failed,reinitialised,evaluations,branch_voted,\
                              branch_at_estimate,detections,depth_term,landmark_term,\
                              centerline_term,cue_error";

/// What to track and where to write it, as the command line gives it.
#[derive(Clone, Debug)]
pub struct TrackInputs {
    /// Airway folder (`airway.json` + `airway.ply`, as `grow` and `generate` write it).
    pub airway_dir: PathBuf,
    /// Folder of the video's frames.
    pub frames_dir: PathBuf,
    /// `camera.json` of the bronchoscope the frames come from (its size must be the frames').
    pub camera_path: PathBuf,
    /// The first frame's pose `world_from_camera` as `"tx ty tz qx qy qz qw"` (LPS mm, unit
    /// quaternion, TUM order).
    pub init: String,
    /// Per-frame times (see the module docs); `None`: frame `i` is at `i / fps` of the camera.
    pub timestamps: Option<PathBuf>,
    /// Tracker parameters.
    pub params: TrackerParams,
    /// Whether to render and write `overlays/`.
    pub overlays: bool,
    /// Output folder.
    pub out_dir: PathBuf,
    /// Replace the files of a non-empty output folder.
    pub force: bool,
}

impl TrackInputs {
    /// Inputs with default tracker parameters, overlays on, no timestamps file, no `force`.
    pub fn new(
        airway_dir: impl Into<PathBuf>,
        frames_dir: impl Into<PathBuf>,
        camera_path: impl Into<PathBuf>,
        init: impl Into<String>,
        out_dir: impl Into<PathBuf>,
    ) -> Self {
        Self {
            airway_dir: airway_dir.into(),
            frames_dir: frames_dir.into(),
            camera_path: camera_path.into(),
            init: init.into(),
            timestamps: None,
            params: TrackerParams::default(),
            overlays: true,
            out_dir: out_dir.into(),
            force: false,
        }
    }
}

/// Why a recording could not be tracked. Paths come last in every message.
#[derive(Debug, thiserror::Error)]
pub enum TrackError {
    /// The airway folder could not be loaded.
    #[error("airway: {0}")]
    Airway(#[from] AirwayError),
    /// `camera.json` is missing or invalid.
    #[error("--camera: {0}")]
    Camera(#[from] CameraError),
    /// The initial pose is not seven numbers with a unit quaternion, or lies outside the lumen.
    #[error("invalid --init {text:?}: {reason}")]
    Init {
        /// What was given.
        text: String,
        /// What is wrong and what is allowed.
        reason: String,
    },
    /// The frames folder cannot be read or holds no frames.
    #[error("{reason}: {}", path.display())]
    Frames {
        /// What is wrong.
        reason: String,
        /// The folder.
        path: PathBuf,
    },
    /// A frame's size is not the camera's.
    #[error(
        "frame {index} is {width}×{height} pixels, but camera.json says {expected_width}×\
         {expected_height} (rescale the frames or the calibration): {}",
        path.display()
    )]
    FrameSize {
        /// Position of the frame in the sorted list.
        index: usize,
        /// Its width, pixels.
        width: u32,
        /// Its height, pixels.
        height: u32,
        /// The camera's width.
        expected_width: u32,
        /// The camera's height.
        expected_height: u32,
        /// The frame.
        path: PathBuf,
    },
    /// A frame is not a readable PNG or JPEG image.
    #[error("cannot read frame {index} as a PNG or JPEG image ({reason}): {}", path.display())]
    FrameUnreadable {
        /// Position of the frame in the sorted list.
        index: usize,
        /// What the decoder said.
        reason: String,
        /// The frame.
        path: PathBuf,
    },
    /// A line of the timestamps file is not a time.
    #[error("timestamps line {line}: {reason}: {}", path.display())]
    Timestamps {
        /// 1-based line number.
        line: usize,
        /// What is wrong and what is allowed.
        reason: String,
        /// The file.
        path: PathBuf,
    },
    /// The timestamps file cannot be read at all (missing, a folder, not UTF-8).
    #[error("cannot read the timestamps file ({reason}): {}", path.display())]
    TimestampsUnreadable {
        /// Why.
        reason: String,
        /// The file.
        path: PathBuf,
    },
    /// The timestamps file has a different number of times than there are frames.
    #[error(
        "timestamps file has {times} times but the frames folder has {frames} frames (one time \
         per frame, in the frames' order): {}",
        path.display()
    )]
    TimestampCount {
        /// Times in the file.
        times: usize,
        /// Frames in the folder.
        frames: usize,
        /// The file.
        path: PathBuf,
    },
    /// The output folder is a file, or not empty without `force`.
    #[error("{reason}: {}", path.display())]
    Output {
        /// What is there and which flag to pass.
        reason: String,
        /// The folder.
        path: PathBuf,
    },
    /// A model output NaN or infinite values on every frame of the video: it is broken, and
    /// nothing is written.
    #[error(
        "{flag}: the model output NaN or infinite values on all {frames} frames, so it is \
         broken (check the export, --depth-input/--landmark-input and the normalisation); \
         allowed: a model whose output is finite on at least one frame. Frame 0: {first}"
    )]
    BrokenModel {
        /// The flag that named the model (`--depth-model`, `--landmark-model`).
        flag: String,
        /// Frames in the video.
        frames: usize,
        /// The first frame's error, ending with the model file.
        first: String,
    },
    /// The tracker could not be set up (parameters, map).
    #[error("tracker: {0}")]
    Tracker(#[from] TrackerError),
    /// The overlay renderer could not be set up.
    #[error("overlay renderer: {0}")]
    Render(#[from] RenderError),
    /// An overlay frame could not be encoded.
    #[error("cannot encode the overlay of frame {index}: {reason}")]
    Overlay {
        /// The frame.
        index: usize,
        /// What the encoder said.
        reason: String,
    },
    /// Writing the outputs failed.
    #[error("{0}")]
    Dataset(#[from] DatasetError),
}

impl TrackError {
    /// Whether the error is the user's input (a flag, a file, a frame): exit code 2.
    pub fn is_bad_input(&self) -> bool {
        match self {
            TrackError::Airway(e) => !matches!(e, AirwayError::Io { .. }),
            TrackError::Tracker(e) => {
                matches!(e, TrackerError::Params(_) | TrackerError::InitialPose)
            }
            TrackError::Render(_) | TrackError::Overlay { .. } | TrackError::Dataset(_) => false,
            TrackError::Camera(_)
            | TrackError::Init { .. }
            | TrackError::Frames { .. }
            | TrackError::FrameSize { .. }
            | TrackError::FrameUnreadable { .. }
            | TrackError::Timestamps { .. }
            | TrackError::TimestampsUnreadable { .. }
            | TrackError::TimestampCount { .. }
            | TrackError::Output { .. }
            | TrackError::BrokenModel { .. } => true,
        }
    }
}

/// How far tracking is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TrackProgress {
    /// Frames tracked.
    pub done: usize,
    /// Frames in the video.
    pub total: usize,
}

/// What a finished job says (`summary.json`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TrackSummary {
    /// The cue source's name.
    pub cue_source: String,
    /// Frames tracked.
    pub frames: usize,
    /// Frames the tracker marked failed (no usable cue, or the cost above τ).
    pub failed_frames: usize,
    /// Frames whose cue source returned an error (counted in `failed_frames` too).
    pub cue_errors: usize,
    /// The first cue error, `frame N: message` (`null` when there was none); every one is in
    /// the `cue_error` column of `frames.csv`.
    pub first_cue_error: Option<String>,
    /// Re-initialisations.
    pub reinit_count: usize,
    /// Frames at which it re-initialised.
    pub reinit_frames: Vec<usize>,
    /// `Tracker::track` time per frame, milliseconds: the tracking loop proper.
    pub track_ms_per_frame: Timing,
    /// Cue source time per frame (network inference), milliseconds.
    pub cue_ms_per_frame: Timing,
    /// Everything per frame (decode, cues, tracking, overlay, writing), milliseconds.
    pub total_ms_per_frame: Timing,
    /// Cost evaluations per frame.
    pub evaluations_per_frame: Timing,
    /// The output folder.
    #[serde(skip)]
    pub out_dir: PathBuf,
}

/// A checked recording, ready to track (see the module docs).
#[derive(Debug)]
pub struct Recording {
    camera: Camera,
    initial: Pose,
    frames: Vec<PathBuf>,
    times_s: Vec<f64>,
    map: TrackerMap,
    params: TrackerParams,
    overlays: bool,
    out_dir: PathBuf,
}

impl Recording {
    /// Checks every input (step 1 of the module docs) and builds the tracker map. Writes
    /// nothing.
    pub fn open(inputs: &TrackInputs) -> Result<Recording, TrackError> {
        let camera = Camera::load(&inputs.camera_path)?;
        let initial = parse_init(&inputs.init)?;
        inputs.params.validate().map_err(TrackerError::from)?;
        check_out_dir(
            &inputs.out_dir,
            inputs.force,
            "est.tum, frames.csv, summary.json and overlays/",
            |reason, path| TrackError::Output { reason, path },
        )?;
        let frames = list_frames(&inputs.frames_dir)?;
        for (index, path) in frames.iter().enumerate() {
            let (width, height) = read_dimensions(index, path)?;
            check_size(index, path, width, height, &camera)?;
        }
        let times_s = match &inputs.timestamps {
            Some(path) => read_timestamps(path, frames.len())?,
            None => (0..frames.len()).map(|i| i as f64 / camera.fps).collect(),
        };
        let airway = Airway::load(&inputs.airway_dir)?;
        if !airway.inside(initial.translation_mm) {
            return Err(TrackError::Init {
                text: inputs.init.clone(),
                reason: format!(
                    "it puts the camera at {:?} mm, outside the airway lumen (the first frame's \
                     pose must be inside the airway of {})",
                    initial.translation_mm.to_array(),
                    inputs.airway_dir.display()
                ),
            });
        }
        let map = TrackerMap::new(&airway)?;
        Ok(Recording {
            camera,
            initial,
            frames,
            times_s,
            map,
            params: inputs.params.clone(),
            overlays: inputs.overlays,
            out_dir: inputs.out_dir.clone(),
        })
    }

    /// The frame camera.
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// The tracker map of the airway (branch names for a landmark model's outputs).
    pub fn map(&self) -> &TrackerMap {
        &self.map
    }

    /// The frames, in tracking order.
    pub fn frames(&self) -> &[PathBuf] {
        &self.frames
    }

    /// Each frame's time, seconds.
    pub fn times_s(&self) -> &[f64] {
        &self.times_s
    }

    /// Tracks every frame with cues from `source` and writes the outputs (step 2 of the module
    /// docs); `progress` is called after each frame.
    pub fn track(
        &self,
        source: &mut dyn CueSource,
        progress: &mut dyn FnMut(TrackProgress),
    ) -> Result<TrackSummary, TrackError> {
        let mut tracker = Tracker::new(&self.map, &self.camera, &self.params, self.initial)?;
        let renderer = if self.overlays {
            Some(CpuRenderer::new(&self.camera)?)
        } else {
            None
        };
        let stage = Staging::begin(&self.out_dir)?;
        let overlay_dir = stage.dir.join(OVERLAY_DIR);
        let (w, h) = (self.camera.width, self.camera.height);
        let total = self.frames.len();
        let mut clip = Clip::new(w, h, source.clip_len());
        let mut est = Vec::with_capacity(total);
        let mut csv = format!("{CSV_HEADER}\n");
        let mut timings = Timings::default();
        let mut failed_frames = 0;
        let mut cue_errors = CueErrors::default();
        let mut reinit_frames = Vec::new();
        let mut virtual_view = Frame::default();
        for (index, path) in self.frames.iter().enumerate() {
            let frame_started = Instant::now();
            clip.push(decode_frame(index, path, &self.camera)?);
            let views = clip.views();
            let t_s = self.times_s[index];
            let input = CueInput {
                index,
                t_s,
                clip: &views,
                truth: None,
            };
            let started = Instant::now();
            let (cues, cue_error) = match source.cues(&input) {
                Ok(c) => (Some(c), None),
                Err(e) => {
                    cue_errors.add(index, &e);
                    (None, Some(e.to_string()))
                }
            };
            timings.cue_ms.push(ms_since(started));
            let started = Instant::now();
            let estimate = tracker.track(cues.as_ref());
            timings.track_ms.push(ms_since(started));
            timings.evaluations.push(estimate.evaluations as f64);
            failed_frames += usize::from(estimate.failed);
            if estimate.reinit {
                reinit_frames.push(index);
            }
            let pose = estimate.world_from_camera;
            est.push(StampedPose { t_s, pose });
            let detections = cues.as_ref().map_or(0, |c| {
                c.landmarks
                    .iter()
                    .filter(|d| d.score >= self.params.min_landmark_score)
                    .count()
            });
            let airway = self.map.airway();
            let branch_at = airway
                .branch_at(pose.translation_mm)
                .and_then(|b| self.map.branch_name(b));
            let file = path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            let term = |v: Option<f64>| v.map_or_else(String::new, |v| format!("{v:.6}"));
            let _ = writeln!(
                csv,
                "{index},{},{t_s:.6},{:.6},{},{},{},{},{},{detections},{},{},{},{}",
                csv_field(&file),
                estimate.cost,
                u8::from(estimate.failed),
                u8::from(estimate.reinit),
                estimate.evaluations,
                csv_field(estimate.branch_voted.as_deref().unwrap_or("")),
                csv_field(branch_at.unwrap_or("")),
                term(estimate.terms.depth),
                term(estimate.terms.landmarks),
                term(estimate.terms.centerline),
                csv_field(cue_error.as_deref().unwrap_or("")),
            );
            if let Some(renderer) = &renderer {
                renderer.render_into(self.map.scene(), &pose, RGB_ONLY, &mut virtual_view);
                let projected =
                    self.map
                        .landmarks()
                        .labels(&self.camera, &self.map.scene().bvh, &pose);
                let mut header = format!("#{index} C {:.3}", estimate.cost);
                if estimate.failed {
                    header.push_str(" FAIL");
                }
                if estimate.reinit {
                    header.push_str(" REINIT");
                }
                let detections = cues.as_ref().map_or(&[][..], |c| &c.landmarks[..]);
                let pixels = overlay::compose(&overlay::OverlayInput {
                    width: w,
                    height: h,
                    real: clip.newest(),
                    virtual_rgb: &virtual_view.rgb,
                    detections,
                    min_score: self.params.min_landmark_score,
                    projected: &projected,
                    header: &header,
                    alarm: estimate.failed,
                });
                let png = encode_rgb_png(&pixels, w, h).map_err(|e| TrackError::Overlay {
                    index,
                    reason: e.to_string(),
                })?;
                write_atomic(&overlay_dir.join(format!("{index:06}.png")), &png)?;
            }
            timings.total_ms.push(ms_since(frame_started));
            progress(TrackProgress {
                done: index + 1,
                total,
            });
        }
        // The rule of scenarios/README.md ("ONNX cues"): non-finite output on every frame is a
        // broken model, refused before anything is moved into the output folder.
        if let Some((source_name, first)) = cue_errors.broken_model(total) {
            let flag = match source_name {
                "onnx-landmarks" => "--landmark-model",
                "onnx-depth" => "--depth-model",
                other => other,
            };
            return Err(TrackError::BrokenModel {
                flag: flag.to_owned(),
                frames: total,
                first: first.to_owned(),
            });
        }
        let summary = TrackSummary {
            cue_source: source.name().to_owned(),
            frames: total,
            failed_frames,
            cue_errors: cue_errors.frames,
            first_cue_error: cue_errors.first_line(),
            reinit_count: reinit_frames.len(),
            reinit_frames,
            track_ms_per_frame: Timing::of(&timings.track_ms),
            cue_ms_per_frame: Timing::of(&timings.cue_ms),
            total_ms_per_frame: Timing::of(&timings.total_ms),
            evaluations_per_frame: Timing::of(&timings.evaluations),
            out_dir: self.out_dir.clone(),
        };
        write_atomic(&stage.dir.join(EST_FILE), to_tum(&est).as_bytes())?;
        write_atomic(&stage.dir.join(FRAMES_CSV), csv.as_bytes())?;
        let json = serde_json::to_string_pretty(&summary).unwrap_or_default() + "\n";
        write_atomic(&stage.dir.join(SUMMARY_FILE), json.as_bytes())?;
        stage.commit()?;
        Ok(summary)
    }
}

/// Checks every input, tracks every frame with cues from `source`, and writes the outputs:
/// [`Recording::open`] then [`Recording::track`].
pub fn track_recording(
    inputs: &TrackInputs,
    source: &mut dyn CueSource,
    progress: &mut dyn FnMut(TrackProgress),
) -> Result<TrackSummary, TrackError> {
    Recording::open(inputs)?.track(source, progress)
}

/// Parses the initial pose `"tx ty tz qx qy qz qw"` (mm, unit quaternion within 1e-3).
pub fn parse_init(text: &str) -> Result<Pose, TrackError> {
    text.parse::<Pose>().map_err(|e| TrackError::Init {
        text: text.to_owned(),
        reason: e.to_string(),
    })
}

/// Colour only, for the overlay's virtual view.
const RGB_ONLY: Channels = Channels {
    rgb: true,
    normals: false,
    branch_ids: false,
};

/// Per-frame samples for the summary's timings.
#[derive(Default)]
struct Timings {
    track_ms: Vec<f64>,
    cue_ms: Vec<f64>,
    total_ms: Vec<f64>,
    evaluations: Vec<f64>,
}

fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// A CSV field, quoted when it holds a comma, a quote or a line break.
fn csv_field(text: &str) -> String {
    if text.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", text.replace('"', "\"\""))
    } else {
        text.to_owned()
    }
}

/// The frames of `dir`: files with a [`FRAME_EXTENSIONS`] extension, sorted by file name.
fn list_frames(dir: &Path) -> Result<Vec<PathBuf>, TrackError> {
    let entries = fs::read_dir(dir).map_err(|e| TrackError::Frames {
        reason: format!("cannot read the --frames folder ({e})"),
        path: dir.to_path_buf(),
    })?;
    let mut frames = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| TrackError::Frames {
            reason: format!("cannot list the --frames folder ({e})"),
            path: dir.to_path_buf(),
        })?;
        let path = entry.path();
        let is_frame = path.extension().is_some_and(|ext| {
            let ext = ext.to_string_lossy().to_ascii_lowercase();
            FRAME_EXTENSIONS.contains(&ext.as_str())
        });
        if is_frame && path.is_file() {
            frames.push(path);
        }
    }
    frames.sort_by(|a, b| a.file_name().cmp(&b.file_name()));
    if frames.is_empty() {
        return Err(TrackError::Frames {
            reason: "no frames (*.png, *.jpg, *.jpeg) in the --frames folder".to_owned(),
            path: dir.to_path_buf(),
        });
    }
    Ok(frames)
}

fn open_image(
    index: usize,
    path: &Path,
) -> Result<image::ImageReader<std::io::BufReader<fs::File>>, TrackError> {
    let unreadable = |reason: String| TrackError::FrameUnreadable {
        index,
        reason,
        path: path.to_path_buf(),
    };
    image::ImageReader::open(path)
        .map_err(|e| unreadable(e.to_string()))?
        .with_guessed_format()
        .map_err(|e| unreadable(e.to_string()))
}

/// A frame's size from its header alone.
fn read_dimensions(index: usize, path: &Path) -> Result<(u32, u32), TrackError> {
    open_image(index, path)?
        .into_dimensions()
        .map_err(|e| TrackError::FrameUnreadable {
            index,
            reason: e.to_string(),
            path: path.to_path_buf(),
        })
}

fn check_size(
    index: usize,
    path: &Path,
    width: u32,
    height: u32,
    camera: &Camera,
) -> Result<(), TrackError> {
    if (width, height) == (camera.width, camera.height) {
        Ok(())
    } else {
        Err(TrackError::FrameSize {
            index,
            width,
            height,
            expected_width: camera.width,
            expected_height: camera.height,
            path: path.to_path_buf(),
        })
    }
}

/// A frame's pixels as interleaved 8-bit sRGB (grey and 16-bit images converted).
fn decode_frame(index: usize, path: &Path, camera: &Camera) -> Result<Vec<u8>, TrackError> {
    let image = open_image(index, path)?
        .decode()
        .map_err(|e| TrackError::FrameUnreadable {
            index,
            reason: e.to_string(),
            path: path.to_path_buf(),
        })?
        .into_rgb8();
    check_size(index, path, image.width(), image.height(), camera)?;
    Ok(image.into_raw())
}

/// The timestamps file: the first number of every non-blank, non-`#` line, seconds.
fn read_timestamps(path: &Path, frames: usize) -> Result<Vec<f64>, TrackError> {
    let text = fs::read_to_string(path).map_err(|e| TrackError::TimestampsUnreadable {
        reason: e.to_string(),
        path: path.to_path_buf(),
    })?;
    let mut times: Vec<f64> = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let bad = |reason: String| TrackError::Timestamps {
            line: i + 1,
            reason,
            path: path.to_path_buf(),
        };
        let first = line.split_whitespace().next().unwrap_or_default();
        let t_s: f64 = first.parse().map_err(|_| {
            bad(format!(
                "expected a time in seconds as the first number, got {first:?}"
            ))
        })?;
        if !t_s.is_finite() {
            return Err(bad(format!("time {first} is not finite")));
        }
        if let Some(&previous) = times.last()
            && t_s <= previous
        {
            return Err(bad(format!(
                "time {t_s} s does not come after the previous frame's {previous} s (times \
                 must increase strictly)"
            )));
        }
        times.push(t_s);
    }
    if times.len() != frames {
        return Err(TrackError::TimestampCount {
            times: times.len(),
            frames,
            path: path.to_path_buf(),
        });
    }
    Ok(times)
}

/// The hidden folder the outputs are written into, inside the output folder; moved into place
/// by [`Staging::commit`], removed (with an output folder it created) when dropped before.
struct Staging {
    out_dir: PathBuf,
    dir: PathBuf,
    created_out: bool,
    committed: bool,
}

impl Staging {
    fn begin(out_dir: &Path) -> Result<Staging, TrackError> {
        let io = bronchosim::dataset::io_err;
        let created_out = !out_dir.exists();
        fs::create_dir_all(out_dir).map_err(io("create folder", out_dir))?;
        let dir = out_dir.join(format!(".track.partial-{}", std::process::id()));
        if dir.exists() {
            fs::remove_dir_all(&dir).map_err(io("remove", &dir))?;
        }
        fs::create_dir_all(dir.join(OVERLAY_DIR)).map_err(io("create folder", &dir))?;
        Ok(Staging {
            out_dir: out_dir.to_path_buf(),
            dir,
            created_out,
            committed: false,
        })
    }

    /// Moves every staged output into the output folder, replacing files of the same names.
    fn commit(mut self) -> Result<(), TrackError> {
        let overlays = self.dir.join(OVERLAY_DIR);
        let has_overlays = fs::read_dir(&overlays).is_ok_and(|mut r| r.next().is_some());
        let mut names = vec![EST_FILE, FRAMES_CSV, SUMMARY_FILE];
        if has_overlays {
            names.push(OVERLAY_DIR);
        }
        for name in names {
            let from = self.dir.join(name);
            let to = self.out_dir.join(name);
            if to.is_dir() {
                fs::remove_dir_all(&to).map_err(|source| DatasetError::Io {
                    action: "remove the previous",
                    source,
                    path: to.clone(),
                })?;
            }
            fs::rename(&from, &to).map_err(|source| DatasetError::Io {
                action: "rename",
                source,
                path: to.clone(),
            })?;
        }
        let _ = fs::remove_dir_all(&self.dir);
        self.committed = true;
        Ok(())
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        if !self.committed {
            let _ = fs::remove_dir_all(&self.dir);
            if self.created_out {
                // Only removes the folder if nothing else was put there meanwhile.
                let _ = fs::remove_dir(&self.out_dir);
            }
        }
    }
}
