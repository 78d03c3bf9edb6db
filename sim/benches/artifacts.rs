//! Artifact synthesis benchmarks (issue 4, item 3).
//!
//! - `apply_all_256`: [`apply`] at 256×256 with every kind active at intensity 0.6 (motion blur
//!   from four accumulated sub-frames, bubbles, mucus, specular, over- and underexposure,
//!   defocus, red-out, noise, compression), on the global rayon pool;
//! - `apply_light_256`: the common case of noise and compression only;
//! - `apply_one_256/<kind>`: each kind alone on the sharp frame (where the time goes).
//!
//! The clean frame is the CPU renderer's view inside an analytic cylinder (radius 8 mm), the tip
//! 1.5 mm from the wall and turned towards it, so that depth-driven kinds have work to do.
//!
//! Run: `cargo bench -p bronchosim --bench artifacts`.

use std::hint::black_box;

use bronchosim::artifacts::{
    ActiveArtifact, ArtifactInput, ArtifactKind, accumulate_subframes, apply, blur_length_px,
};
use bronchosim::camera::Camera;
use bronchosim::pose::Pose;
use bronchosim::raycast::shapes::closed_cylinder;
use bronchosim::render::{
    Appearance, Channels, CpuRenderer, Frame, MucosaTexture, Scene, TextureParams,
};
use criterion::{Criterion, criterion_group, criterion_main};
use glam::{Quat, Vec3};

fn setup() -> (Camera, Frame, Vec<u8>, f32) {
    let camera = Camera::default_bronchoscope()
        .scaled(256, 256)
        .expect("valid camera");
    let texture = MucosaTexture::bake(1, &TextureParams::default()).expect("bakes");
    let appearance = Appearance {
        light_power: 20.0,
        ..Appearance::default()
    };
    let scene = Scene::new(closed_cylinder(8.0, 60.0, 96, 60, 0), appearance, texture)
        .expect("valid scene");
    let renderer = CpuRenderer::new(&camera).expect("valid renderer");
    let pose = |dx: f32| Pose::new(Quat::from_rotation_y(0.5), Vec3::new(6.5 - dx, 0.0, 10.0));
    let clean = renderer.render(&scene, &pose(0.0), Channels::ALL);
    let subframes: Vec<Frame> = (0..4)
        .map(|k| renderer.render(&scene, &pose(0.1 * k as f32), Channels::ALL))
        .collect();
    let rgb: Vec<&[u8]> = subframes.iter().map(|f| f.rgb.as_flattened()).collect();
    let blurred = accumulate_subframes(&rgb, 256, 256);
    let blur_px = blur_length_px(&camera, &clean.depth_mm, &pose(0.0), &pose(0.3));
    (camera, clean, blurred, blur_px)
}

fn bench(c: &mut Criterion) {
    let (camera, clean, blurred, blur_px) = setup();
    let input = ArtifactInput {
        camera: &camera,
        frame_index: 12,
        t_s: 0.8,
        seed: 7,
        clean: &clean,
        blurred_rgb: Some(&blurred),
        blur_px,
        wall_contact: false,
    };
    let all: Vec<ActiveArtifact> = ArtifactKind::ALL
        .iter()
        .enumerate()
        .map(|(i, &kind)| ActiveArtifact {
            kind,
            intensity: 0.6,
            region: None,
            occurrence: i as u32,
            phase: 0.3,
        })
        .collect();
    let light: Vec<ActiveArtifact> = all
        .iter()
        .filter(|a| matches!(a.kind, ArtifactKind::Noise | ArtifactKind::Compression))
        .copied()
        .collect();
    c.bench_function("apply_all_256", |b| {
        b.iter(|| black_box(apply(black_box(&input), black_box(&all))))
    });
    let sharp = ArtifactInput {
        blurred_rgb: None,
        ..input
    };
    c.bench_function("apply_light_256", |b| {
        b.iter(|| black_box(apply(black_box(&sharp), black_box(&light))))
    });
    // One kind at a time, to show where the time goes.
    let mut group = c.benchmark_group("apply_one_256");
    group.sample_size(10);
    for a in &all {
        let one = [*a];
        group.bench_function(a.kind.as_str(), |b| {
            b.iter(|| black_box(apply(black_box(&sharp), black_box(&one))))
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
