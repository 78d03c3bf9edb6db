//! `track` end to end: generate a small clean dataset over the fixture airway, track its `rgb/`
//! frames as a recorded video with the committed ONNX depth fixture (depth from the
//! inverse-square law of the tip's light), and score `est.tum` against the dataset's
//! `poses.tum` as `bronchosim eval` does.

use std::path::{Path, PathBuf};

use bronchosim::pose::read_tum;
use bronchosim_scenarios::generate::{GenerateOptions, generate};
use bronchosim_scenarios::track::{
    CSV_HEADER, EST_FILE, FRAMES_CSV, OVERLAY_DIR, TrackInputs, track_recording,
};
use bronchosim_tracker::cues::DepthOutput;
use bronchosim_tracker::cues::onnx::{OnnxDepthCue, OnnxDepthParams};
use bronchosim_tracker::metrics::{TrajectoryMetrics, frame_errors};

use crate::fixtures::{SEED, airway_dir};

/// Frames of the video.
const FRAMES: usize = 12;

/// The committed depth fixture.
fn depth_model() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tools/onnx_fixtures/depth_inverse_square.onnx")
}

/// Writes a clean 64×64 dataset of [`FRAMES`] frames down the trachea towards the RMB.
fn dataset(out: &Path) {
    let text = format!(
        r#"schema = 1

[scenario]
name = "track-e2e"
seed = {SEED}

[airway]
path = "{airway}"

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
        airway = airway_dir().display()
    );
    let scenario = bronchosim_scenarios::from_str(&text, "track-e2e.toml").expect("scenario");
    generate(&scenario, out, &GenerateOptions::default(), &|_| {}).expect("generate");
}

#[test]
fn a_generated_video_tracks_with_the_onnx_depth_fixture_and_evaluates() {
    let root = tempfile::tempdir().expect("tempdir");
    let data = root.path().join("data");
    dataset(&data);
    let gt = read_tum(&data.join("poses.tum")).expect("poses.tum");
    let first = gt[0].pose;
    let (p, q) = (first.translation_mm, first.rotation);
    let init = format!("{} {} {} {} {} {} {}", p.x, p.y, p.z, q.x, q.y, q.z, q.w);

    let mut params = OnnxDepthParams::new(depth_model());
    params.output = DepthOutput::Depth;
    (params.input_width, params.input_height) = (64, 64);
    let mut source = OnnxDepthCue::load(&params).expect("the committed fixture loads");

    let out = root.path().join("track");
    let inputs = TrackInputs::new(
        airway_dir(),
        data.join("rgb"),
        data.join("camera.json"),
        init,
        &out,
    );
    let summary = track_recording(&inputs, &mut source, &mut |_| {}).expect("track");
    assert_eq!(summary.frames, FRAMES);
    assert_eq!(summary.cue_errors, 0, "the fixture fails no frame");
    assert_eq!(summary.cue_source, "onnx-depth");

    let est = read_tum(&out.join(EST_FILE)).expect("est.tum");
    assert_eq!(est.len(), FRAMES, "one pose per frame");
    let csv = std::fs::read_to_string(out.join(FRAMES_CSV)).expect("frames.csv");
    assert_eq!(csv.lines().next(), Some(CSV_HEADER));
    assert_eq!(csv.lines().count(), FRAMES + 1);
    for i in 0..FRAMES {
        assert!(
            out.join(format!("{OVERLAY_DIR}/{i:06}.png")).is_file(),
            "overlay {i} missing"
        );
    }

    // `bronchosim eval --gt poses.tum --est est.tum`: every frame pairs by time, and the
    // figures are finite.
    let errors = frame_errors(&gt, &est);
    assert_eq!(errors.len(), FRAMES, "est.tum's times are the dataset's");
    let metrics = TrajectoryMetrics::from_errors(&errors).expect("metrics");
    assert!(metrics.ate_mean_mm.is_finite() && metrics.ate_rmse_mm.is_finite());
    assert!(metrics.angle_mean_deg.is_finite());
    assert!((0.0..=1.0).contains(&metrics.sr5));
    // Started at the truth on a slow, clean flight, depth alone keeps it close.
    assert!(
        metrics.ate_max_mm < 10.0,
        "ATE {:.2} mm mean, {:.2} mm max",
        metrics.ate_mean_mm,
        metrics.ate_max_mm
    );
}
