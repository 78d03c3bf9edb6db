//! ONNX cue benchmarks (issue 7, item 6): what one frame of the ONNX cue sources costs, model
//! run by tract included.
//!
//! - `onnx_depth_256_to_378`: the depth fixture `tools/onnx_fixtures/depth_inverse_square.onnx`
//!   on a 256×256 rendered frame (the default bronchoscope looking down a closed cylinder, the
//!   default appearance): resize to 378×378, normalise, run, resize the 189×189 output back to
//!   256×256;
//! - `onnx_landmarks_clip16_224`: the landmark fixture `landmarks_clip.onnx` on a 16-frame clip
//!   of 256×256 frames resized to 224×224, in steady state (each call brings one new frame;
//!   the other 15 are reused from the source's cache).
//!
//! Run: `cargo bench -p bronchosim-tracker --features onnx --bench onnx`.

use std::hint::black_box;
use std::path::PathBuf;

use bronchosim::camera::Camera;
use bronchosim::pose::Pose;
use bronchosim::raycast::shapes::closed_cylinder;
use bronchosim::render::{Appearance, Channels, CpuRenderer, MucosaTexture, Scene};
use bronchosim_tracker::cues::onnx::{OnnxDepthCue, OnnxLandmarkCue};
use bronchosim_tracker::cues::{
    CueInput, CueSource, DepthOutput, OnnxDepthParams, OnnxLandmarkParams, RgbFrame,
};
use criterion::{Criterion, criterion_group, criterion_main};
use glam::Vec3;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../tools/onnx_fixtures")
        .join(name)
}

/// A 256×256 RGB frame of the default bronchoscope inside a closed cylinder.
fn rgb_frame() -> Vec<u8> {
    let camera = Camera::default_bronchoscope();
    let scene = Scene::new(
        closed_cylinder(8.0, 120.0, 128, 60, 0),
        Appearance::default(),
        MucosaTexture::flat(),
    )
    .expect("valid scene");
    let renderer = CpuRenderer::new(&camera).expect("valid camera");
    let pose = Pose::looking(
        Vec3::new(0.0, 0.0, 10.0),
        Vec3::new(0.05, 0.03, 1.0),
        Vec3::Y,
    )
    .expect("valid pose");
    let frame = renderer.render(
        &scene,
        &pose,
        Channels {
            rgb: true,
            ..Channels::DEPTH
        },
    );
    assert_eq!((frame.width, frame.height), (256, 256));
    frame.rgb.iter().flatten().copied().collect()
}

fn bench_onnx(c: &mut Criterion) {
    let pixels = rgb_frame();
    let view = RgbFrame {
        width: 256,
        height: 256,
        pixels: &pixels,
    };
    let mut depth = OnnxDepthCue::load(&OnnxDepthParams {
        output: DepthOutput::Depth,
        ..OnnxDepthParams::new(fixture("depth_inverse_square.onnx"))
    })
    .expect("the depth fixture loads");
    let clip = [view];
    c.bench_function("onnx_depth_256_to_378", |b| {
        b.iter(|| {
            let input = CueInput {
                index: 0,
                t_s: 0.0,
                clip: &clip,
                truth: None,
            };
            black_box(depth.cues(&input).expect("cues"))
        })
    });

    let mut landmarks = OnnxLandmarkCue::load(&OnnxLandmarkParams::new(
        fixture("landmarks_clip.onnx"),
        fixture("landmarks_clip.names.json"),
    ))
    .expect("the landmark fixture loads");
    let clip16 = vec![view; 16];
    let mut index = 15;
    c.bench_function("onnx_landmarks_clip16_224", |b| {
        b.iter(|| {
            index += 1;
            let input = CueInput {
                index,
                t_s: 0.0,
                clip: &clip16,
                truth: None,
            };
            black_box(landmarks.cues(&input).expect("cues"))
        })
    });
}

criterion_group!(benches, bench_onnx);
criterion_main!(benches);
