//! wgpu renderer benchmarks (issue 3, item 9): every channel at 256×256 on whatever adapter
//! exists (Mesa lavapipe on the dev machine; a real GPU where there is one).
//!
//! - `gpu_all_256`: one pose per submit, every channel, read back into a `Frame`;
//! - `gpu_depth_256`: one pose per submit, depth only;
//! - `gpu_all_256_batch8`: eight poses per submit (criterion reports frames/s via throughput);
//! - `gpu_depth_256_batch8`: depth only, eight poses per submit.
//!
//! The scene and poses are those of `benches/render.rs` (the real adult airway,
//! `anatomy::grow(TreeParams::adult(), 1)` meshed by `mesh::build` with default parameters,
//! camera at eight points of the trachea looking down towards the carina), so CPU and GPU
//! figures compare directly. Building the scene takes tens of seconds before the first
//! measurement.
//!
//! Run: `cargo bench -p bronchosim --features gpu --bench gpu`. Without an adapter the bench
//! prints why and measures nothing.

use std::hint::black_box;

use bronchosim::anatomy::{AirwayTree, TreeParams, grow};
use bronchosim::camera::Camera;
use bronchosim::gpu::{GpuContext, GpuRenderer, GpuScene};
use bronchosim::mesh::{MeshParams, build};
use bronchosim::pose::Pose;
use bronchosim::render::{Appearance, Channels, MucosaTexture, Scene, TextureParams};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use glam::Vec3;

fn scene() -> (Scene, AirwayTree) {
    let tree = grow(&TreeParams::adult(), 1).expect("the adult preset grows");
    let mesh = build(&tree, &MeshParams::default()).expect("the adult airway meshes");
    let texture = MucosaTexture::bake(1, &TextureParams::default()).expect("bakes");
    let scene = Scene::new(mesh, Appearance::default(), texture)
        .expect("valid scene")
        .with_cartilage_from_tree(&tree);
    (scene, tree)
}

/// Eight poses on the trachea's centerline (20–80 % of the way down), looking at the carina
/// with a little tilt (as in `benches/render.rs`).
fn poses(tree: &AirwayTree) -> Vec<Pose> {
    let trachea = tree.root().expect("a trachea");
    let points = &trachea.points_mm;
    let (Some(&top), Some(&carina)) = (points.first(), points.last()) else {
        panic!("the trachea has a centerline");
    };
    (0..8)
        .map(|i| {
            let f = 0.2 + 0.6 * i as f32 / 7.0;
            let eye = top.lerp(carina, f);
            let tilt = Vec3::new(0.1 * (f * 9.0).cos(), 0.08 * (f * 7.0).sin(), 0.0);
            Pose::looking(eye, (carina - top).normalize() + tilt, Vec3::Y).expect("valid pose")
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
    let (scene, tree) = scene();
    eprintln!("scene: {} triangles", scene.mesh.triangle_count());
    let gpu_scene = GpuScene::new(&context, &scene).expect("uploads");
    let camera = Camera::default_bronchoscope();
    let poses = poses(&tree);
    let mut renderer = GpuRenderer::with_batch(&context, &gpu_scene, &camera, poses.len() as u32)
        .expect("renderer");

    let mut k = 0usize;
    c.bench_function("gpu_all_256", |b| {
        b.iter(|| {
            k = (k + 1) % poses.len();
            black_box(renderer.render(&poses[k], Channels::ALL).expect("renders"));
        })
    });
    c.bench_function("gpu_depth_256", |b| {
        b.iter(|| {
            k = (k + 1) % poses.len();
            black_box(
                renderer
                    .render(&poses[k], Channels::DEPTH)
                    .expect("renders"),
            );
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
