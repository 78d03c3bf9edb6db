//! wgpu renderer benchmarks (issue 3, item 9): every channel at 256×256 on whatever adapter
//! exists (Mesa lavapipe on the dev machine; a real GPU where there is one).
//!
//! - `gpu_all_256`: one pose per submit, every channel, read back into a `Frame`;
//! - `gpu_all_256_batch8`: eight poses per submit (criterion reports frames/s via throughput);
//! - `gpu_depth_256_batch8`: depth only, eight poses per submit.
//!
//! The scene and poses are those of `benches/render.rs` (an open tube network of ≈ 0.45 M
//! triangles, camera in the trachea looking down), so CPU and GPU figures compare directly.
//!
//! Run: `cargo bench -p bronchosim --features gpu --bench gpu`. Without an adapter the bench
//! prints why and measures nothing.

use std::hint::black_box;

use bronchosim::camera::Camera;
use bronchosim::gpu::{GpuContext, GpuRenderer, GpuScene};
use bronchosim::pose::Pose;
use bronchosim::raycast::shapes::tube_network;
use bronchosim::render::{Appearance, Channels, MucosaTexture, Scene, TextureParams};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use glam::Vec3;

fn scene() -> Scene {
    let mesh = tube_network(9.0, 110.0, 7, 48, 1.0);
    let texture = MucosaTexture::bake(1, &TextureParams::default()).expect("bakes");
    Scene::new(mesh, Appearance::default(), texture).expect("valid scene")
}

/// Poses along the trachea, looking down with a little tilt (as in `benches/render.rs`).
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

fn bench_gpu(c: &mut Criterion) {
    let context = match GpuContext::new() {
        Ok(context) => context,
        Err(error) => {
            eprintln!("skipping GPU benchmarks: {error}");
            return;
        }
    };
    eprintln!("adapter: {}", context.describe());
    let scene = scene();
    eprintln!("scene: {} triangles", scene.mesh.triangle_count());
    let gpu_scene = GpuScene::new(&context, &scene).expect("uploads");
    let camera = Camera::default_bronchoscope();
    let poses = poses();
    let mut renderer = GpuRenderer::with_batch(&context, &gpu_scene, &camera, poses.len() as u32)
        .expect("renderer");

    let mut k = 0usize;
    c.bench_function("gpu_all_256", |b| {
        b.iter(|| {
            k = (k + 1) % poses.len();
            black_box(renderer.render(&poses[k], Channels::ALL).expect("renders"));
        })
    });
    let mut group = c.benchmark_group("gpu_batch8");
    group.throughput(Throughput::Elements(poses.len() as u64));
    group.bench_function("gpu_all_256_batch8", |b| {
        b.iter(|| {
            black_box(
                renderer
                    .render_batch(&poses, Channels::ALL)
                    .expect("renders"),
            )
        })
    });
    group.bench_function("gpu_depth_256_batch8", |b| {
        b.iter(|| {
            black_box(
                renderer
                    .render_batch(&poses, Channels::DEPTH)
                    .expect("renders"),
            )
        })
    });
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = bench_gpu
}
criterion_main!(benches);
