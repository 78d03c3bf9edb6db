//! CPU renderer benchmarks (issue 3, item 9).
//!
//! - `cpu_depth_256`: depth only at 256×256 on the global rayon pool (target ≥ 300 frames/s on
//!   the 2-core dev machine, i.e. ≤ 3.33 ms);
//! - `cpu_all_256`: every channel at 256×256;
//! - `fast_path_32`: the tracker's [`DepthRenderer`] at 32×32 with branch ids, one core (target
//!   ≤ 0.15 ms per call).
//!
//! The scene is the real adult airway (`anatomy::grow(TreeParams::adult(), 1)` meshed by
//! `mesh::build` with default parameters, ≈ 0.33 M triangles), with the camera at eight points
//! along the trachea looking down towards the carina. Building it takes a while (tens of
//! seconds) before the first measurement.
//!
//! Run: `cargo bench -p bronchosim --bench render`.

use std::hint::black_box;

use bronchosim::anatomy::{AirwayTree, TreeParams, grow};
use bronchosim::camera::Camera;
use bronchosim::mesh::{MeshParams, build};
use bronchosim::pose::Pose;
use bronchosim::render::{
    Appearance, Channels, CpuRenderer, DepthRenderer, Frame, MucosaTexture, Scene, TextureParams,
};
use criterion::{Criterion, criterion_group, criterion_main};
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
/// with a little tilt (a flight's worth of variety).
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

fn bench_render(c: &mut Criterion) {
    let (scene, tree) = scene();
    let poses = poses(&tree);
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
