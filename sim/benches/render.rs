//! CPU renderer benchmarks (issue 3, item 9).
//!
//! - `cpu_depth_256`: depth only at 256×256 on the global rayon pool (target ≥ 300 frames/s on
//!   the 2-core dev machine, i.e. ≤ 3.33 ms);
//! - `cpu_all_256`: every channel at 256×256;
//! - `fast_path_32`: the tracker's [`DepthRenderer`] at 32×32 with branch ids, one core (target
//!   ≤ 0.15 ms per call).
//!
//! The scene is an open tube network with a realistic triangle count (≈ 0.45 M, comparable to
//! an adult airway mesh), camera in the trachea looking down towards the carina.
//!
//! Run: `cargo bench -p bronchosim --bench render`.

use std::hint::black_box;

use bronchosim::camera::Camera;
use bronchosim::pose::Pose;
use bronchosim::raycast::shapes::tube_network;
use bronchosim::render::{
    Appearance, Channels, CpuRenderer, DepthRenderer, Frame, MucosaTexture, Scene, TextureParams,
};
use criterion::{Criterion, criterion_group, criterion_main};
use glam::Vec3;

fn scene() -> Scene {
    let mesh = tube_network(9.0, 110.0, 7, 48, 1.0);
    let texture = MucosaTexture::bake(1, &TextureParams::default()).expect("bakes");
    Scene::new(mesh, Appearance::default(), texture).expect("valid scene")
}

/// Poses along the trachea, looking down with a little tilt (a flight's worth of variety).
fn poses() -> Vec<Pose> {
    (0..8)
        .map(|i| {
            let f = i as f32 / 8.0;
            let eye = Vec3::new(
                2.0 * (f * 6.0).sin(),
                1.5 * (f * 4.0).cos(),
                -20.0 - 70.0 * f,
            );
            let forward = Vec3::new(0.15 * (f * 5.0).cos(), 0.1 * (f * 3.0).sin(), -1.0);
            Pose::looking(eye, forward, Vec3::Y).expect("valid pose")
        })
        .collect()
}

fn bench_render(c: &mut Criterion) {
    let scene = scene();
    let poses = poses();
    eprintln!(
        "scene: {} triangles, {} BVH nodes, depth {}",
        scene.mesh.triangle_count(),
        scene.bvh.nodes.len(),
        scene.bvh.depth
    );

    let camera = Camera::default_bronchoscope();
    let renderer = CpuRenderer::new(&camera).expect("valid camera");
    let mut frame = Frame::default();
    let mut k = 0usize;
    c.bench_function("cpu_depth_256", |b| {
        b.iter(|| {
            k = (k + 1) % poses.len();
            renderer.render_into(&scene, &poses[k], Channels::DEPTH, &mut frame);
            black_box(&frame.depth_mm);
        })
    });
    c.bench_function("cpu_all_256", |b| {
        b.iter(|| {
            k = (k + 1) % poses.len();
            renderer.render_into(&scene, &poses[k], Channels::ALL, &mut frame);
            black_box(&frame.rgb);
        })
    });

    let small = camera.scaled(32, 32).expect("valid camera");
    let fast = DepthRenderer::new(&small).expect("valid camera");
    let mut depth = vec![0.0f32; fast.pixel_count()];
    let mut ids = vec![0u16; fast.pixel_count()];
    c.bench_function("fast_path_32", |b| {
        b.iter(|| {
            k = (k + 1) % poses.len();
            fast.render(&scene, &poses[k], &mut depth, Some(&mut ids))
                .expect("buffer sizes match");
            black_box((&depth, &ids));
        })
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30);
    targets = bench_render
}
criterion_main!(benches);
