//! Tests of the ONNX cue sources on the fixtures of `tools/onnx_fixtures/` (made by its
//! `make_fixtures.py`): tract against onnxruntime's recorded outputs, the depth fixture on
//! rendered frames, the clip interface and name mapping of the landmark fixture, and every
//! load-time and run-time error.

use std::path::PathBuf;
use std::sync::OnceLock;

use bronchosim::render::{Appearance, Channels, CpuRenderer, MucosaTexture, Scene};

use super::*;
use crate::cues::{CombinedCues, absrel_after_fit};
use crate::testkit;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../tools/onnx_fixtures")
        .join(name)
}

fn depth_params(model: &str, side: u32) -> OnnxDepthParams {
    OnnxDepthParams {
        input_width: side,
        input_height: side,
        output: DepthOutput::Depth,
        ..OnnxDepthParams::new(fixture(model))
    }
}

fn landmark_params() -> OnnxLandmarkParams {
    OnnxLandmarkParams {
        min_score: 0.0,
        ..OnnxLandmarkParams::new(
            fixture("landmarks_clip.onnx"),
            fixture("landmarks_clip.names.json"),
        )
    }
}

fn input<'a>(index: usize, clip: &'a [RgbFrame<'a>]) -> CueInput<'a> {
    CueInput {
        index,
        t_s: index as f64 / 30.0,
        clip,
        truth: None,
    }
}

fn frame(width: u32, height: u32, pixels: &[u8]) -> RgbFrame<'_> {
    RgbFrame {
        width,
        height,
        pixels,
    }
}

/// The reference depth frame of `make_fixtures.py`: colour k of pixel (x, y) is
/// `(3x + 5y + 50k + x·y/64) mod 256`.
fn reference_depth_frame(w: usize, h: usize) -> Vec<u8> {
    let mut px = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        for x in 0..w {
            for k in 0..3 {
                px.push(((3 * x + 5 * y + 50 * k + x * y / 64) % 256) as u8);
            }
        }
    }
    px
}

/// The reference clip of `make_fixtures.py`: frame t has a dark 40×40 square centred at
/// (40 + 8t, 112) on a background `180 + (x + y) mod 40 − 10k`.
fn reference_clip_frame(t: usize) -> Vec<u8> {
    let (cx, cy) = (40 + 8 * t as i64, 112i64);
    let mut px = Vec::with_capacity(224 * 224 * 3);
    for y in 0..224i64 {
        for x in 0..224i64 {
            let inside = (x - cx).abs() < 20 && (y - cy).abs() < 20;
            for k in 0..3 {
                px.push(if inside {
                    30
                } else {
                    (180 + (x + y) % 40 - 10 * k) as u8
                });
            }
        }
    }
    px
}

#[test]
fn depth_fixture_matches_onnxruntime() {
    let mut cue = OnnxDepthCue::load(&depth_params("depth_inverse_square.onnx", 378))
        .unwrap_or_else(|e| panic!("{e}"));
    let pixels = reference_depth_frame(378, 378);
    let (w, h, got) = cue
        .raw_output(&frame(378, 378, &pixels))
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!((w, h), (189, 189));
    let bytes = std::fs::read(fixture("reference/depth_inverse_square_378.f32")).expect("ref");
    let want: Vec<f32> = bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    assert_eq!(want.len(), got.len());
    let worst = got
        .iter()
        .zip(&want)
        .map(|(g, w)| ((g - w) / w).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-4, "largest relative difference {worst}");
    // The input exercises the model: the output is far from constant.
    let (lo, hi) = want
        .iter()
        .fold((f32::MAX, f32::MIN), |(l, h), &v| (l.min(v), h.max(v)));
    assert!(hi > 2.0 * lo, "{lo}..{hi}");
}

#[test]
fn landmark_fixture_matches_onnxruntime() {
    let mut cue = OnnxLandmarkCue::load(&landmark_params()).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(cue.names(), ["Trachea", "RMB", "LMB"]);
    assert_eq!(cue.clip_len(), 16);
    let frames: Vec<Vec<u8>> = (0..16).map(reference_clip_frame).collect();
    let views: Vec<RgbFrame<'_>> = frames.iter().map(|p| frame(224, 224, p)).collect();
    let cues = cue
        .cues(&input(15, &views))
        .unwrap_or_else(|e| panic!("{e}"));
    let text = std::fs::read_to_string(fixture("reference/reference.json")).expect("ref");
    let reference: serde_json::Value = serde_json::from_str(&text).expect("json");
    let rows = reference["landmarks"]["rows"].as_array().expect("rows");
    assert_eq!(cues.landmarks.len(), rows.len());
    for (det, row) in cues.landmarks.iter().zip(rows) {
        let r: Vec<f32> = row
            .as_array()
            .expect("row")
            .iter()
            .map(|v| v.as_f64().expect("number") as f32)
            .collect();
        assert!((det.score - r[0]).abs() < 1e-4, "{det:?} {r:?}");
        assert!((det.u - (r[1] * 224.0 - 0.5)).abs() < 1e-2, "{det:?} {r:?}");
        assert!((det.v - (r[2] * 224.0 - 0.5)).abs() < 1e-2, "{det:?} {r:?}");
    }
}

/// A coarse adult airway with the default appearance and a flat texture, and RGB + depth
/// frames along the test flight at 96×96.
fn rendered() -> &'static Vec<(Vec<u8>, Vec<f32>)> {
    static FRAMES: OnceLock<Vec<(Vec<u8>, Vec<f32>)>> = OnceLock::new();
    FRAMES.get_or_init(|| {
        let scene = Scene::new(
            testkit::airway().mesh().clone(),
            Appearance::default(),
            MucosaTexture::flat(),
        )
        .expect("scene");
        let camera = bronchosim::camera::Camera::default_bronchoscope()
            .scaled(96, 96)
            .expect("camera");
        let renderer = CpuRenderer::new(&camera).expect("renderer");
        let channels = Channels {
            rgb: true,
            ..Channels::DEPTH
        };
        testkit::flight(6, 12.0, 60.0)
            .iter()
            .map(|pose| {
                let f = renderer.render(&scene, pose, channels);
                (f.rgb.iter().flatten().copied().collect(), f.depth_mm)
            })
            .collect()
    })
}

/// The physics fixture genuinely estimates depth: after the scale-and-shift fit its AbsRel
/// on rendered frames is small, and far below that of the frame's brightness itself (which is
/// also monotonic in distance, but not affine in it).
#[test]
fn depth_fixture_estimates_relative_depth_on_rendered_frames() {
    let mut cue = OnnxDepthCue::load(&depth_params("depth_inverse_square.onnx", 96))
        .unwrap_or_else(|e| panic!("{e}"));
    let (mut model_sum, mut brightness_sum) = (0.0, 0.0);
    let frames = rendered();
    for (i, (rgb, depth_mm)) in frames.iter().enumerate() {
        let views = [frame(96, 96, rgb)];
        let cues = cue
            .cues(&input(i, &views))
            .unwrap_or_else(|e| panic!("{e}"));
        let depth = cues.depth.expect("depth");
        assert_eq!(
            (depth.width, depth.height),
            (96, 96),
            "resized to the frame"
        );
        let absrel = absrel_after_fit(&depth, depth_mm, 96, 96).expect("absrel");
        let brightness = DepthCue {
            width: 96,
            height: 96,
            values: rgb.chunks_exact(3).map(|p| f32::from(p[1])).collect(),
            kind: DepthKind::Relative,
        };
        let base = absrel_after_fit(&brightness, depth_mm, 96, 96).expect("absrel");
        println!("frame {i}: AbsRel {absrel:.3} (brightness {base:.3})");
        model_sum += absrel;
        brightness_sum += base;
    }
    let n = frames.len() as f64;
    let (model, brightness) = (model_sum / n, brightness_sum / n);
    println!("mean AbsRel {model:.3}, brightness {brightness:.3}");
    assert!(model < 0.25, "{model}");
    assert!(model < 0.7 * brightness, "{model} vs {brightness}");
}

#[test]
fn depth_output_is_resized_to_the_frame_and_channel_order_is_applied() {
    let mut rgb = OnnxDepthCue::load(&depth_params("depth_inverse_square.onnx", 32))
        .unwrap_or_else(|e| panic!("{e}"));
    let mut bgr = OnnxDepthCue::load(&OnnxDepthParams {
        channels: ChannelOrder::Bgr,
        ..depth_params("depth_inverse_square.onnx", 32)
    })
    .unwrap_or_else(|e| panic!("{e}"));
    let pixels = reference_depth_frame(40, 24);
    let swapped: Vec<u8> = pixels
        .chunks_exact(3)
        .flat_map(|p| [p[2], p[1], p[0]])
        .collect();
    let views = [frame(40, 24, &pixels)];
    let a = rgb.cues(&input(0, &views)).expect("cues");
    let depth = a.depth.as_ref().expect("depth");
    assert_eq!((depth.width, depth.height), (40, 24));
    assert_eq!(depth.values.len(), 40 * 24);
    assert_eq!(depth.kind, DepthKind::Relative);
    let swapped_views = [frame(40, 24, &swapped)];
    let b = bgr.cues(&input(0, &swapped_views)).expect("cues");
    assert_eq!(
        a, b,
        "BGR planes of the swapped frame are the RGB planes of the frame"
    );
    let c = bgr.cues(&input(1, &views)).expect("cues");
    assert_ne!(a, c, "the channel order matters");
    // Disparity output is reported as such.
    let mut disparity = OnnxDepthCue::load(&OnnxDepthParams {
        output: DepthOutput::Disparity,
        ..depth_params("depth_inverse_square.onnx", 32)
    })
    .expect("loads");
    let d = disparity.cues(&input(0, &views)).expect("cues");
    assert_eq!(d.depth.map(|d| d.kind), Some(DepthKind::Disparity));
}

/// Frames of the landmark tests: uniform grey, with a dark square centred at (`cx`, 112)
/// when `cx` is given.
fn spot(cx: Option<i64>) -> Vec<u8> {
    let mut px = Vec::with_capacity(224 * 224 * 3);
    for y in 0..224i64 {
        for x in 0..224i64 {
            let dark = cx.is_some_and(|cx| (x - cx).abs() < 16 && (y - 112).abs() < 16);
            px.extend([if dark { 20 } else { 170 }; 3]);
        }
    }
    px
}

fn detection<'a>(cues: &'a Cues, name: &str) -> &'a LandmarkDetection {
    cues.landmarks
        .iter()
        .find(|d| d.branch == name)
        .unwrap_or_else(|| panic!("no {name} in {cues:?}"))
}

#[test]
fn landmark_clip_is_ordered_padded_and_mapped_to_names() {
    let grey = spot(None);
    let left = spot(Some(50));
    // The newest frame has the dark spot: the model weighs it most.
    let mut clip: Vec<&[u8]> = vec![&grey; 15];
    clip.push(&left);
    let views: Vec<RgbFrame<'_>> = clip.iter().map(|p| frame(224, 224, p)).collect();
    let mut cue = OnnxLandmarkCue::load(&landmark_params()).expect("loads");
    let newest = cue.cues(&input(15, &views)).expect("cues");
    // The oldest frame has it instead (a fresh source: frame numbers of a new video).
    clip.reverse();
    let views: Vec<RgbFrame<'_>> = clip.iter().map(|p| frame(224, 224, p)).collect();
    let mut cue = OnnxLandmarkCue::load(&landmark_params()).expect("loads");
    let oldest = cue.cues(&input(15, &views)).expect("cues");
    // The fixture's soft arg-min is soft: a spot in one frame of 16 pulls the estimate part of
    // the way from the centre (112) towards it (50); in the oldest frame, much less.
    let (n, o) = (detection(&newest, "Trachea"), detection(&oldest, "Trachea"));
    assert!(n.u < 105.0 && n.u < o.u - 5.0, "{n:?} vs {o:?}");
    assert!((n.v - 111.5).abs() < 2.0, "{n:?}");
    assert!(n.score > o.score, "{n:?} vs {o:?}");
    // Row 1 (`RMB`) looks in the left half, row 2 (`LMB`) in the right half.
    assert!(detection(&newest, "RMB").u < 112.0);
    assert!(detection(&newest, "LMB").u >= 111.0);
    assert!(detection(&newest, "RMB").score > detection(&newest, "LMB").score);
    // At the start of a video the single frame fills the clip: as strong as 16 copies.
    let mut cue = OnnxLandmarkCue::load(&landmark_params()).expect("loads");
    let first = cue
        .cues(&input(0, &[frame(224, 224, &left)]))
        .expect("cues");
    let copies: Vec<RgbFrame<'_>> = (0..16).map(|_| frame(224, 224, &left)).collect();
    let mut cue = OnnxLandmarkCue::load(&landmark_params()).expect("loads");
    let full = cue.cues(&input(20, &copies)).expect("cues");
    assert_eq!(first, full);
    let f = detection(&first, "Trachea");
    assert!(
        (f.u - 50.0).abs() < 4.0 && (f.v - 112.0).abs() < 4.0,
        "{f:?}"
    );
    assert!(f.score > n.score + 0.3, "{f:?} vs {n:?}");
    // min_score drops the weak rows.
    let mut strict = OnnxLandmarkCue::load(&OnnxLandmarkParams {
        min_score: 0.99,
        ..landmark_params()
    })
    .expect("loads");
    let views: Vec<RgbFrame<'_>> = (0..16).map(|_| frame(224, 224, &grey)).collect();
    assert!(
        strict
            .cues(&input(0, &views))
            .expect("cues")
            .landmarks
            .is_empty()
    );
}

#[test]
fn combined_source_takes_depth_from_one_and_landmarks_from_the_other() {
    let depth = OnnxDepthCue::load(&OnnxDepthParams {
        input_width: 32,
        input_height: 32,
        ..depth_params("depth_inverse_square.onnx", 32)
    })
    .expect("loads");
    let landmarks = OnnxLandmarkCue::load(&landmark_params()).expect("loads");
    let mut both = CombinedCues::new(Box::new(depth), Box::new(landmarks));
    assert_eq!(both.name(), "onnx-depth+onnx-landmarks");
    assert_eq!(both.clip_len(), 16);
    let left = spot(Some(50));
    let views: Vec<RgbFrame<'_>> = (0..16).map(|_| frame(224, 224, &left)).collect();
    let cues = both.cues(&input(15, &views)).expect("cues");
    assert_eq!(cues.depth.map(|d| (d.width, d.height)), Some((224, 224)));
    assert_eq!(cues.landmarks.len(), 3);
    // A failing depth model fails the frame.
    let nan = OnnxDepthCue::load(&depth_params("nan_depth.onnx", 8)).expect("loads");
    let landmarks = OnnxLandmarkCue::load(&landmark_params()).expect("loads");
    let mut both = CombinedCues::new(Box::new(nan), Box::new(landmarks));
    assert!(matches!(
        both.cues(&input(15, &views)),
        Err(CueError::NonFinite { .. })
    ));
}

/// The message of a load error, which must name the file.
fn load_error(params: &OnnxDepthParams) -> (OnnxError, String) {
    let err = OnnxDepthCue::load(params).expect_err("refused");
    let msg = err.to_string();
    assert!(
        msg.ends_with(&params.model.display().to_string()),
        "the file comes last: {msg}"
    );
    (err, msg)
}

#[test]
fn bad_models_are_refused_with_the_file_and_what_is_allowed() {
    let (err, msg) = load_error(&depth_params("no_such_model.onnx", 8));
    assert!(matches!(err, OnnxError::Read { .. }), "{msg}");
    assert!(msg.contains("no such file"), "{msg}");
    let (err, msg) = load_error(&depth_params("landmarks_clip.names.json", 8));
    assert!(matches!(err, OnnxError::Read { .. }), "{msg}");
    let (err, msg) = load_error(&depth_params("bad_rank.onnx", 8));
    assert!(matches!(err, OnnxError::Input { .. }), "{msg}");
    assert!(
        msg.contains("rank-3") && msg.contains("[1, 3, input_height"),
        "{msg}"
    );
    let (err, msg) = load_error(&depth_params("bad_type.onnx", 8));
    assert!(matches!(err, OnnxError::Input { .. }), "{msg}");
    assert!(msg.contains("U8") && msg.contains("allowed: f32"), "{msg}");
    let (err, msg) = load_error(&depth_params("bad_output.onnx", 8));
    assert!(matches!(err, OnnxError::Output { .. }), "{msg}");
    assert!(msg.contains("[1, 1, h, w]"), "{msg}");
    // A model with a fixed input size other than the settings'.
    let (err, msg) = load_error(&depth_params("nan_depth.onnx", 16));
    assert!(matches!(err, OnnxError::Input { .. }), "{msg}");
    assert!(
        msg.contains("[1, 3, 8, 8]") && msg.contains("[1, 3, 16, 16]"),
        "{msg}"
    );
    // Settings out of range name the field.
    let err = OnnxDepthCue::load(&OnnxDepthParams {
        input_width: 0,
        ..depth_params("depth_inverse_square.onnx", 8)
    })
    .expect_err("refused");
    let msg = err.to_string();
    assert!(matches!(err, OnnxError::Params(_)), "{msg}");
    assert!(msg.contains("onnx_depth.input_width"), "{msg}");
}

#[test]
fn bad_landmark_models_and_sidecars_are_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let write = |name: &str, text: &str| {
        let p = dir.path().join(name);
        std::fs::write(&p, text).expect("write");
        p
    };
    let check = |params: OnnxLandmarkParams, file: &PathBuf, wanted: &str| {
        let err = OnnxLandmarkCue::load(&params).expect_err("refused");
        let msg = err.to_string();
        assert!(msg.contains(wanted), "{msg}");
        assert!(msg.ends_with(&file.display().to_string()), "{msg}");
        err
    };
    for (text, wanted) in [
        ("[\"Trachea\", \"RMB\"]", "for 2 names"),
        ("{\"names\": []}", "JSON array"),
        ("[]", "empty"),
        ("[\"RMB\", \"\", \"LMB\"]", "name 1 is empty"),
        ("[\"RMB\", \"LMB\", \"RMB\"]", "appears twice"),
    ] {
        let names = write("names.json", text);
        let params = OnnxLandmarkParams {
            names: names.clone(),
            ..landmark_params()
        };
        let file = if wanted == "for 2 names" {
            params.model.clone()
        } else {
            names
        };
        check(params, &file, wanted);
    }
    let params = OnnxLandmarkParams {
        names: dir.path().join("missing.json"),
        ..landmark_params()
    };
    let file = params.names.clone();
    check(params, &file, "cannot read");
    // The fixture takes 16 frames of 224×224.
    let params = OnnxLandmarkParams {
        clip_len: 8,
        ..landmark_params()
    };
    let file = params.model.clone();
    check(params, &file, "[1, 16, 3, 224, 224]");
    // A depth model is no landmark model: its output is a map.
    let names = write("two.json", "[\"RMB\", \"LMB\"]");
    let params = OnnxLandmarkParams {
        model: fixture("depth_inverse_square.onnx"),
        names,
        clip_len: 1,
        input_width: 16,
        input_height: 16,
        ..landmark_params()
    };
    let file = params.model.clone();
    let err = check(params, &file, "[1, N, 3]");
    assert!(matches!(err, OnnxError::Output { .. }), "{err}");
}

#[test]
fn nan_outputs_fail_the_frame_and_tracking_can_go_on() {
    let mut cue = OnnxDepthCue::load(&depth_params("nan_depth.onnx", 8)).expect("loads");
    let pixels = reference_depth_frame(8, 8);
    let views = [frame(8, 8, &pixels)];
    for index in 0..2 {
        let err = cue.cues(&input(index, &views)).expect_err("NaN");
        let msg = err.to_string();
        assert!(matches!(err, CueError::NonFinite { .. }), "{msg}");
        assert!(err.is_non_finite() && err.source_name() == "onnx-depth");
        assert!(
            msg.contains("64 of 64 output values are not finite"),
            "{msg}"
        );
        assert!(msg.ends_with("nan_depth.onnx"), "{msg}");
    }
    let names = tempfile::NamedTempFile::new().expect("temp");
    std::fs::write(names.path(), "[\"RMB\", \"LMB\"]").expect("write");
    let mut cue = OnnxLandmarkCue::load(&OnnxLandmarkParams {
        model: fixture("nan_landmarks.onnx"),
        names: names.path().to_path_buf(),
        clip_len: 1,
        input_width: 8,
        input_height: 8,
        ..landmark_params()
    })
    .expect("a single-frame model loads");
    assert_eq!(cue.clip_len(), 1);
    let err = cue.cues(&input(0, &views)).expect_err("NaN");
    assert!(matches!(err, CueError::NonFinite { .. }), "{err}");
    assert_eq!(err.source_name(), "onnx-landmarks");
    assert!(err.to_string().contains("`RMB`"), "{err}");
}

#[test]
fn frames_of_the_wrong_size_are_bad_input() {
    let mut cue =
        OnnxDepthCue::load(&depth_params("depth_inverse_square.onnx", 16)).expect("loads");
    let pixels = reference_depth_frame(20, 10);
    let short = &pixels[..pixels.len() - 3];
    let err = cue
        .cues(&input(0, &[frame(20, 10, short)]))
        .expect_err("short buffer");
    assert!(matches!(err, CueError::BadInput { .. }), "{err}");
    assert!(
        err.to_string().contains("has 600 bytes, this one 597"),
        "{err}"
    );
    let err = cue
        .cues(&input(0, &[frame(0, 10, &[])]))
        .expect_err("empty");
    assert!(err.to_string().contains("at least 1×1"), "{err}");
    cue.cues(&input(0, &[frame(20, 10, &pixels)]))
        .expect("the first frame fixes the size");
    let err = cue
        .cues(&input(1, &[frame(10, 20, &pixels)]))
        .expect_err("another size");
    assert!(
        err.to_string().contains("the video's frames are 20×10"),
        "{err}"
    );
    let err = cue.cues(&input(2, &[])).expect_err("no frame");
    assert!(matches!(err, CueError::BadInput { .. }), "{err}");
}
