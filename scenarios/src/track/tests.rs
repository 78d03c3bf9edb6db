//! `track` on a small generated dataset (a coarse adult airway, 64×64 frames), with a cue
//! source that reads depth off image brightness the way the ONNX test fixture does, and the
//! refusals of bad input.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use bronchosim::airway::Airway;
use bronchosim::anatomy::{TreeParams, grow};
use bronchosim::mesh::{MeshParams, build};
use bronchosim::pose::read_tum;
use bronchosim_tracker::cues::{CueError, CueInput, CueSource, Cues, DepthCue, DepthKind};
use bronchosim_tracker::metrics::frame_errors;

use super::*;
use crate::generate::{GenerateOptions, generate};

/// Frames of the fixture video.
const FRAMES: usize = 8;

/// A fixed folder under the system's temporary folder, built once by `make` (into a staging
/// folder renamed into place, so that concurrent test processes never see half a folder).
fn cached_dir(name: &str, ready: &str, make: impl FnOnce(&Path)) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "bronchosim-scenarios-track-{name}-v{}",
        env!("CARGO_PKG_VERSION")
    ));
    if dir.join(ready).is_file() {
        return dir;
    }
    let staging = dir.with_extension(format!("partial-{}", std::process::id()));
    let _ = fs::remove_dir_all(&staging);
    make(&staging);
    if fs::rename(&staging, &dir).is_err() {
        // Another process got there first with the same files.
        let _ = fs::remove_dir_all(&staging);
    }
    dir
}

/// A grown adult airway (seed 3) meshed at a coarse 0.9 mm voxel, as a folder.
fn airway_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        cached_dir("airway-seed3", "airway.ply", |dir| {
            let tree = grow(&TreeParams::adult(), 3).expect("grow");
            let params = MeshParams {
                voxel_mm: 0.9,
                ..MeshParams::default()
            };
            let mesh = build(&tree, &params).expect("mesh");
            Airway::new(tree, mesh)
                .expect("airway")
                .save(dir)
                .expect("save");
        })
    })
}

/// A generated dataset of [`FRAMES`] clean 64×64 frames down the trachea into the RMB.
fn dataset_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let airway = airway_dir();
        cached_dir("dataset", "poses.tum", |dir| {
            let text = format!(
                r#"schema = 1

[scenario]
name = "track-fixture"
seed = 3

[airway]
path = "{}"

[camera]
width = 64
height = 64

[flight]
kind = "route"
route = ["Trachea", "RMB", "RIB"]
start_mm = 60.0
insertion_speed_mm_per_s = 10.0
frames = {FRAMES}

[render]
channels = ["rgb"]
"#,
                airway.display()
            );
            let scenario = crate::from_str(&text, "track-fixture.toml").expect("scenario");
            generate(&scenario, dir, &GenerateOptions::default(), &|_| {}).expect("generate");
        })
    })
}

/// The first pose of the dataset's `poses.tum` as `--init` text.
fn init_text() -> String {
    let first = read_tum(&dataset_dir().join("poses.tum")).expect("poses")[0].pose;
    let (p, q) = (first.translation_mm, first.rotation);
    format!("{} {} {} {} {} {} {}", p.x, p.y, p.z, q.x, q.y, q.z, q.w)
}

fn inputs(frames_dir: &Path, out_dir: &Path) -> TrackInputs {
    TrackInputs::new(
        airway_dir(),
        frames_dir,
        dataset_dir().join("camera.json"),
        init_text(),
        out_dir,
    )
}

/// Copies the dataset's frames into `dir`, optionally as JPEG.
fn copy_frames(dir: &Path, jpeg: bool) {
    fs::create_dir_all(dir).expect("mkdir");
    for i in 0..FRAMES {
        let from = dataset_dir().join(format!("rgb/{i:06}.png"));
        if jpeg {
            let img = image::open(&from).expect("png").into_rgb8();
            img.save(dir.join(format!("{i:06}.jpg"))).expect("jpeg");
        } else {
            fs::copy(&from, dir.join(format!("{i:06}.png"))).expect("copy");
        }
    }
}

/// Relative depth from brightness: the scope's light falls off as 1/z², so 1/√(luminance),
/// smoothed over 3×3 pixels against the mucosa's texture; holes where the image is black.
/// Records the clip lengths it was given.
struct IntensityDepth {
    clip_len: usize,
    clips: Vec<usize>,
}

impl IntensityDepth {
    fn new(clip_len: usize) -> Self {
        Self {
            clip_len,
            clips: Vec::new(),
        }
    }
}

fn linear(c: u8) -> f32 {
    let c = f32::from(c) / 255.0;
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

impl CueSource for IntensityDepth {
    fn name(&self) -> &str {
        "intensity"
    }

    fn clip_len(&self) -> usize {
        self.clip_len
    }

    fn cues(&mut self, input: &CueInput<'_>) -> Result<Cues, CueError> {
        self.clips.push(input.clip.len());
        let frame = input.frame().ok_or_else(|| CueError::BadInput {
            source_name: "intensity".into(),
            reason: "no frame".into(),
        })?;
        let (w, h) = (frame.width as usize, frame.height as usize);
        let lum: Vec<f32> = frame
            .pixels
            .chunks_exact(3)
            .map(|p| 0.2126 * linear(p[0]) + 0.7152 * linear(p[1]) + 0.0722 * linear(p[2]))
            .collect();
        let mut values = vec![f32::NAN; w * h];
        for v in 0..h {
            for u in 0..w {
                let (mut sum, mut n) = (0.0, 0.0);
                for y in v.saturating_sub(1)..(v + 2).min(h) {
                    for x in u.saturating_sub(1)..(u + 2).min(w) {
                        sum += lum[y * w + x];
                        n += 1.0;
                    }
                }
                let mean = sum / n;
                if mean > 1e-4 {
                    values[v * w + u] = 1.0 / mean.sqrt();
                }
            }
        }
        Ok(Cues {
            depth: Some(DepthCue {
                width: frame.width,
                height: frame.height,
                values,
                kind: DepthKind::Relative,
            }),
            landmarks: Vec::new(),
        })
    }
}

/// A source whose model always fails.
struct Broken;

impl CueSource for Broken {
    fn name(&self) -> &str {
        "broken"
    }

    fn cues(&mut self, _: &CueInput<'_>) -> Result<Cues, CueError> {
        Err(CueError::Model {
            source_name: "broken".into(),
            reason: "the model, says the test, is broken".into(),
        })
    }
}

/// A depth model that outputs NaN on the frames `nan_on` says, and the intensity depth on the
/// others.
struct NanOn {
    inner: IntensityDepth,
    nan_on: fn(usize) -> bool,
}

impl CueSource for NanOn {
    fn name(&self) -> &str {
        "onnx-depth"
    }

    fn cues(&mut self, input: &CueInput<'_>) -> Result<Cues, CueError> {
        if (self.nan_on)(input.index) {
            return Err(CueError::NonFinite {
                source_name: "onnx-depth".into(),
                reason: "64 of 64 output values are not finite: nan.onnx".into(),
            });
        }
        self.inner.cues(input)
    }
}

fn track(inputs: &TrackInputs, source: &mut dyn CueSource) -> Result<TrackSummary, TrackError> {
    track_recording(inputs, source, &mut |_| {})
}

#[test]
fn tracks_a_generated_video_and_writes_every_output() {
    let root = tempfile::tempdir().expect("tempdir");
    let out = root.path().join("out");
    let mut source = IntensityDepth::new(3);
    let mut seen = Vec::new();
    let summary = track_recording(
        &inputs(&dataset_dir().join("rgb"), &out),
        &mut source,
        &mut |p| seen.push(p),
    )
    .expect("track");
    assert_eq!(summary.frames, FRAMES);
    assert_eq!(summary.cue_source, "intensity");
    assert_eq!(summary.cue_errors, 0);
    assert_eq!(
        seen.last(),
        Some(&TrackProgress {
            done: FRAMES,
            total: FRAMES
        })
    );
    // The clip grows to the source's length and stays there.
    assert_eq!(source.clips, [1, 2, 3, 3, 3, 3, 3, 3]);

    let gt = read_tum(&dataset_dir().join("poses.tum")).expect("gt");
    let est = read_tum(&out.join(EST_FILE)).expect("est");
    assert_eq!(est.len(), FRAMES);
    // Times come from the camera's fps, as the generator's, so every pose pairs with the truth.
    let errors = frame_errors(&gt, &est);
    assert_eq!(errors.len(), FRAMES);
    assert!(
        errors
            .iter()
            .all(|e| e.error_mm.is_finite() && e.angle_deg.is_finite())
    );
    // The tracker starts at the truth and follows a slow, clean flight with depth alone.
    let worst = errors.iter().map(|e| e.error_mm).fold(0.0, f64::max);
    assert!(worst < 10.0, "worst position error {worst} mm");

    let csv = fs::read_to_string(out.join(FRAMES_CSV)).expect("csv");
    let rows: Vec<&str> = csv.lines().collect();
    assert_eq!(rows[0], CSV_HEADER);
    assert_eq!(rows.len(), FRAMES + 1);
    assert!(rows[1].starts_with("0,000000.png,0.000000,"), "{}", rows[1]);
    let columns = CSV_HEADER.split(',').count();
    assert!(rows.iter().all(|r| r.split(',').count() == columns));
    let failed = rows[1..]
        .iter()
        .filter(|r| r.split(',').nth(4) == Some("1"))
        .count();
    assert_eq!(failed, summary.failed_frames);

    for i in 0..FRAMES {
        let img = image::open(out.join(format!("{OVERLAY_DIR}/{i:06}.png"))).expect("overlay");
        assert_eq!((img.width(), img.height()), (64, 64));
    }
    let json: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(out.join(SUMMARY_FILE)).expect("summary"))
            .expect("json");
    assert_eq!(json["frames"], FRAMES);
    // Nothing but the outputs is left in the folder.
    let mut names: Vec<String> = fs::read_dir(&out)
        .expect("out")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, [EST_FILE, FRAMES_CSV, OVERLAY_DIR, SUMMARY_FILE]);
}

#[test]
fn jpeg_frames_and_a_timestamps_file_are_read() {
    let root = tempfile::tempdir().expect("tempdir");
    let frames = root.path().join("frames");
    copy_frames(&frames, true);
    // A note beside the frames is not a frame.
    fs::write(frames.join("notes.txt"), "recorded 2026-12-13").expect("notes");
    let times = root.path().join("times.txt");
    let text: String = (0..FRAMES)
        .map(|i| format!("{}\n", 10.0 + 0.05 * i as f64))
        .collect();
    fs::write(&times, format!("# t_s\n{text}")).expect("times");
    let out = root.path().join("out");
    let mut args = inputs(&frames, &out);
    args.timestamps = Some(times);
    args.overlays = false;
    let summary = track(&args, &mut IntensityDepth::new(1)).expect("track");
    assert_eq!(summary.frames, FRAMES);
    let est = read_tum(&out.join(EST_FILE)).expect("est");
    assert!((est[3].t_s - 10.15).abs() < 1e-9, "{}", est[3].t_s);
    assert!(
        !out.join(OVERLAY_DIR).exists(),
        "overlays were switched off"
    );
}

#[test]
fn a_failing_cue_source_gives_failed_frames_at_the_held_pose() {
    let root = tempfile::tempdir().expect("tempdir");
    let out = root.path().join("out");
    let mut args = inputs(&dataset_dir().join("rgb"), &out);
    args.overlays = false;
    let summary = track(&args, &mut Broken).expect("track");
    assert_eq!(
        (summary.failed_frames, summary.cue_errors),
        (FRAMES, FRAMES)
    );
    let est = read_tum(&out.join(EST_FILE)).expect("est");
    let initial = parse_init(&init_text()).expect("init");
    assert!(est.iter().all(|p| p.pose == initial));
    let csv = fs::read_to_string(out.join(FRAMES_CSV)).expect("csv");
    assert!(
        csv.lines().nth(1).expect("row").ends_with("is broken\""),
        "{csv}"
    );
}

#[test]
fn a_model_that_is_nan_on_every_frame_is_refused_and_nothing_is_written() {
    let root = tempfile::tempdir().expect("tempdir");
    let out = root.path().join("out");
    let mut args = inputs(&dataset_dir().join("rgb"), &out);
    args.overlays = false;
    let mut always = NanOn {
        inner: IntensityDepth::new(1),
        nan_on: |_| true,
    };
    let err = track(&args, &mut always).expect_err("a broken model");
    assert!(
        matches!(err, TrackError::BrokenModel { .. }) && err.is_bad_input(),
        "{err}"
    );
    let msg = err.to_string();
    assert!(
        msg.starts_with("--depth-model:") && msg.ends_with("nan.onnx"),
        "{msg}"
    );
    assert!(!out.exists(), "{msg}: left {out:?} behind");
    // NaN on one frame only is a failed frame, counted and described, and the job goes on.
    let mut once = NanOn {
        inner: IntensityDepth::new(1),
        nan_on: |i| i == 1,
    };
    let summary = track(&args, &mut once).expect("tracks");
    assert_eq!(summary.cue_errors, 1);
    let first = summary.first_cue_error.expect("the first cue error");
    assert!(
        first.starts_with("frame 1: ") && first.ends_with("nan.onnx"),
        "{first}"
    );
}

/// Runs `track` with `edit` applied to fresh inputs; the error, and checks that nothing was
/// written.
fn refused(edit: impl FnOnce(&Path, &mut TrackInputs)) -> TrackError {
    let root = tempfile::tempdir().expect("tempdir");
    let frames = root.path().join("frames");
    copy_frames(&frames, false);
    let out = root.path().join("out");
    let mut args = inputs(&frames, &out);
    edit(root.path(), &mut args);
    let err = track(&args, &mut IntensityDepth::new(1)).expect_err("refused");
    assert!(!out.exists(), "{err}: left {out:?} behind");
    err
}

#[test]
fn bad_input_is_refused_with_the_file_named_and_nothing_written() {
    let err = refused(|root, a| a.frames_dir = root.join("missing"));
    assert!(
        matches!(err, TrackError::Frames { .. }) && err.is_bad_input(),
        "{err}"
    );
    assert!(err.to_string().ends_with("missing"), "{err}");

    let err = refused(|root, _| {
        image::RgbImage::new(32, 32)
            .save(root.join("frames/000003.png"))
            .expect("small frame");
    });
    assert!(
        matches!(err, TrackError::FrameSize { index: 3, .. }),
        "{err}"
    );
    assert!(
        err.to_string()
            .contains("32×32 pixels, but camera.json says 64×64"),
        "{err}"
    );
    assert!(err.to_string().ends_with("000003.png"), "{err}");

    let err = refused(|root, _| {
        fs::write(root.join("frames/000005.png"), b"not a png").expect("garbage");
    });
    assert!(
        matches!(err, TrackError::FrameUnreadable { index: 5, .. }),
        "{err}"
    );
    assert!(
        err.is_bad_input() && err.to_string().ends_with("000005.png"),
        "{err}"
    );

    let err = refused(|root, _| {
        for i in 0..FRAMES {
            let _ = fs::remove_file(root.join(format!("frames/{i:06}.png")));
        }
    });
    assert!(err.to_string().contains("no frames"), "{err}");

    for bad in ["0 0 0 0 0 0", "0 0 0 0 0 0 2", "1 2 3 a 0 0 1"] {
        let err = refused(|_, a| a.init = bad.to_owned());
        assert!(
            matches!(err, TrackError::Init { .. }) && err.is_bad_input(),
            "{err}"
        );
    }
    let err = refused(|_, a| a.init = "500 500 500 0 0 0 1".to_owned());
    assert!(
        err.to_string().contains("outside the airway lumen"),
        "{err}"
    );

    let err = refused(|root, a| {
        let times = root.join("times.txt");
        fs::write(&times, "0.0\n0.1\n0.2\n").expect("times");
        a.timestamps = Some(times);
    });
    assert!(
        matches!(
            err,
            TrackError::TimestampCount {
                times: 3,
                frames: FRAMES,
                ..
            }
        ),
        "{err}"
    );
    let err = refused(|root, a| {
        let times = root.join("times.txt");
        let text: String = (0..FRAMES).map(|i| format!("{}\n", i.min(4))).collect();
        fs::write(&times, text).expect("times");
        a.timestamps = Some(times);
    });
    assert!(
        matches!(err, TrackError::Timestamps { line: 6, .. }),
        "{err}"
    );

    let err = refused(|root, a| a.camera_path = root.join("camera.json"));
    assert!(
        matches!(err, TrackError::Camera(_)) && err.is_bad_input(),
        "{err}"
    );
    let err = refused(|root, a| a.airway_dir = root.join("no-airway"));
    assert!(
        matches!(err, TrackError::Airway(_)) && err.is_bad_input(),
        "{err}"
    );
}

#[test]
fn a_non_empty_output_folder_needs_force_and_keeps_other_files() {
    let root = tempfile::tempdir().expect("tempdir");
    let out = root.path().join("out");
    fs::create_dir_all(out.join(OVERLAY_DIR)).expect("mkdir");
    fs::write(out.join("notes.txt"), "mine").expect("notes");
    fs::write(out.join(OVERLAY_DIR).join("999999.png"), "stale").expect("stale");
    let mut args = inputs(&dataset_dir().join("rgb"), &out);
    let err = track(&args, &mut Broken).expect_err("non-empty");
    assert!(
        err.is_bad_input() && err.to_string().contains("--force"),
        "{err}"
    );
    args.force = true;
    track(&args, &mut Broken).expect("forced");
    assert_eq!(
        fs::read_to_string(out.join("notes.txt")).expect("kept"),
        "mine"
    );
    assert!(
        !out.join(OVERLAY_DIR).join("999999.png").exists(),
        "stale overlay kept"
    );
    assert!(out.join(OVERLAY_DIR).join("000007.png").is_file());
}

#[test]
fn a_truncated_frame_aborts_the_job_and_leaves_nothing_behind() {
    let root = tempfile::tempdir().expect("tempdir");
    let frames = root.path().join("frames");
    copy_frames(&frames, false);
    // The header (and so the size) is intact; the pixels are cut off.
    let path = frames.join("000004.png");
    let bytes = fs::read(&path).expect("frame");
    fs::write(&path, &bytes[..bytes.len().min(60)]).expect("truncate");
    let out = root.path().join("out");
    let recording = Recording::open(&inputs(&frames, &out)).expect("headers are fine");
    assert_eq!(recording.frames().len(), FRAMES);
    let err = recording
        .track(&mut IntensityDepth::new(1), &mut |_| {})
        .expect_err("truncated");
    assert!(
        matches!(err, TrackError::FrameUnreadable { index: 4, .. }),
        "{err}"
    );
    assert!(!out.exists(), "left {out:?} behind");
}

#[test]
fn csv_fields_are_quoted_when_needed() {
    assert_eq!(csv_field("a,b"), "\"a,b\"");
    assert_eq!(csv_field("say \"x\""), "\"say \"\"x\"\"\"");
    assert_eq!(csv_field("plain"), "plain");
}
