//! ONNX cue benchmarks (issue 7, item 6): what one frame of the ONNX cue sources costs, model
//! run by tract included.
//!
//! - `onnx_depth_256_to_378`: the depth fixture `tools/onnx_fixtures/depth_inverse_square.onnx`
//!   on a 256×256 rendered frame of the adult airway (`grow(adult, 1)`, default mesh, texture and
//!   appearance; the default bronchoscope in the trachea looking at the carina): resize to
//!   378×378, normalise, run, resize the 189×189 output back to 256×256;
//! - `onnx_depth_256_to_378_cylinder`: the same on the default bronchoscope looking down a
//!   closed, flat-textured cylinder (this bench's earlier frame, kept so that figures taken
//!   before and after the change compare);
//! - `onnx_landmarks_clip16_224`: the landmark fixture `landmarks_clip.onnx` on a 16-frame clip
//!   of 256×256 frames resized to 224×224, in steady state (each call brings one new frame;
//!   the other 15 are reused from the source's cache).
//!
//! Run: `cargo bench -p bronchosim-tracker --features onnx --bench onnx`.

use std::hint::black_box;
use std::path::PathBuf;

use bronchosim::anatomy::{TreeParams, grow};
use bronchosim::camera::Camera;
use bronchosim::mesh::{MeshParams, build};
use bronchosim::pose::Pose;
use bronchosim::raycast::shapes::closed_cylinder;
use bronchosim::render::{Appearance, Channels, CpuRenderer, MucosaTexture, Scene, TextureParams};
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
fn cylinder_frame() -> Vec<u8> {
    let scene = Scene::new(
        closed_cylinder(8.0, 120.0, 128, 60, 0),
        Appearance::default(),
        MucosaTexture::flat(),
    )
    .expect("valid scene");
    let pose = Pose::looking(
        Vec3::new(0.0, 0.0, 10.0),
        Vec3::new(0.05, 0.03, 1.0),
        Vec3::Y,
    )
    .expect("valid pose");
    rgb_frame(&scene, &pose)
}

/// A 256×256 RGB frame of the adult airway from 40 % down the trachea, looking at the carina.
fn airway_frame() -> Vec<u8> {
    let tree = grow(&TreeParams::adult(), 1).expect("the adult preset grows");
    let mesh = build(&tree, &MeshParams::default()).expect("the adult airway meshes");
    let texture = MucosaTexture::bake(1, &TextureParams::default()).expect("the texture bakes");
    let scene = Scene::new(mesh, Appearance::default(), texture)
        .expect("valid scene")
        .with_cartilage_from_tree(&tree);
    let trachea = tree.root().expect("a trachea");
    let (Some(&top), Some(&carina)) = (trachea.points_mm.first(), trachea.points_mm.last()) else {
        panic!("the trachea has a centerline");
    };
    let pose = Pose::looking(top.lerp(carina, 0.4), carina - top, Vec3::Y).expect("valid pose");
    rgb_frame(&scene, &pose)
}

fn rgb_frame(scene: &Scene, pose: &Pose) -> Vec<u8> {
    let camera = Camera::default_bronchoscope();
    let renderer = CpuRenderer::new(&camera).expect("valid camera");
    let frame = renderer.render(
        scene,
        pose,
        Channels {
            rgb: true,
            ..Channels::DEPTH
        },
    );
    assert_eq!((frame.width, frame.height), (256, 256));
    frame.rgb.iter().flatten().copied().collect()
}

fn bench_onnx(c: &mut Criterion) {
    let mut depth = OnnxDepthCue::load(&OnnxDepthParams {
        output: DepthOutput::Depth,
        ..OnnxDepthParams::new(fixture("depth_inverse_square.onnx"))
    })
    .expect("the depth fixture loads");
    let airway = airway_frame();
    let cylinder = cylinder_frame();
    for (name, pixels) in [
        ("onnx_depth_256_to_378", &airway),
        ("onnx_depth_256_to_378_cylinder", &cylinder),
    ] {
        let clip = [RgbFrame {
            width: 256,
            height: 256,
            pixels,
        }];
        c.bench_function(name, |b| {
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
    }

    let view = RgbFrame {
        width: 256,
        height: 256,
        pixels: &airway,
    };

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
