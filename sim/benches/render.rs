//! CPU renderer benchmarks (issue 3, item 9).
//!
//! - `cpu_depth_256`: depth only at 256×256 on the global rayon pool (target ≥ 300 frames/s on
//!   the 2-core dev machine, i.e. ≤ 3.33 ms);
//! - `cpu_all_256`: every channel at 256×256;
//! - `fast_path_32`: the tracker's [`DepthRenderer`] at 32×32 with branch ids, one core (target
//!   ≤ 0.15 ms per call), each call at the next of the eight poses (a cold cache every call);
//! - `fast_path_32_search`: the same renderer through the poses of eight frames' Powell searches
//!   (60 evaluations each around the eight poses), as the tracker calls it;
//! - `build/bvh_build`: [`Bvh::new`] over the scene's mesh (every airway load, simulated world
//!   and tracker map pays it).
//!
//! The scene is the real adult airway (`anatomy::grow(TreeParams::adult(), 1)` meshed by
//! `mesh::build` with default parameters, ≈ 0.33 M triangles), with the camera at eight points
//! along the trachea looking down towards the carina. Building it takes a while (tens of
//! seconds) before the first measurement.
//!
//! Criterion measures wall time, which a shared, overloaded machine inflates by the load factor,
//! so the bench also prints CPU time per call: the whole process's user + system time (from
//! `/proc/self/stat`, summed over the rayon threads) for the 256×256 frames, and the calling
//! thread's on-CPU time (from `/proc/thread-self/schedstat`) for the one-thread fast path.
//!
//! `RENDER_AB=<side>` (or `1` for 16, 32 and 256) instead compares the traversals on one
//! thread, interleaved: packets, single rays on either tree, and the whole frame's rasterised
//! primary visibility (`RENDER_AB_MODE=<k>` runs only mode `k`).
//!
//! Run: `cargo bench -p bronchosim --bench render`.

use std::hint::black_box;
use std::time::Instant;

use bronchosim::anatomy::{AirwayTree, TreeParams, grow};
use bronchosim::camera::Camera;
use bronchosim::mesh::{MeshParams, build};
use bronchosim::pose::Pose;
use bronchosim::raycast::{Bvh, PrimaryGrid, PrimaryView};
use bronchosim::render::{
    Appearance, Channels, CpuRenderer, DepthRenderer, Frame, MucosaTexture, Scene, TextureParams,
};
use criterion::{Criterion, criterion_group, criterion_main};
use glam::Vec3;
use rand::Rng;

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

/// The poses one tracked frame's Powell search evaluates around `base`, as the tracker calls the
/// fast path: 60 of them (its default `max_evaluations`), each `base` moved along one of its six
/// coordinates in turn (camera-frame x, y, z by up to ±2 mm, then turns about those axes by up to
/// ±2°), by steps from a fixed stream. Consecutive calls of a search see nearly the same walls,
/// so their nodes stay in cache; `fast_path_32` instead jumps between eight poses ≈ 9 mm apart,
/// a new search's worth of cache misses every call.
fn search_poses(base: &Pose, frame: u64) -> Vec<Pose> {
    let mut rng = bronchosim::seed::stream(1, "bench.render.search", frame);
    (0..60)
        .map(|i| {
            let step = rng.random_range(-2.0f32..2.0);
            let axis = [Vec3::X, Vec3::Y, Vec3::Z][i % 3];
            let local = if i % 6 < 3 {
                Pose::new(glam::Quat::IDENTITY, axis * step)
            } else {
                Pose::new(
                    glam::Quat::from_axis_angle(axis, step.to_radians()),
                    Vec3::ZERO,
                )
            };
            base.compose(&local)
        })
        .collect()
}

/// The traversals the A/B compares, in its print order.
const AB_MODES: [&str; 5] = [
    "packets, binary tree + interval test (intersect_packet)",
    "packets, binary tree (intersect_packet_binary)",
    "single rays, wide tree (intersect_range)",
    "single rays, binary tree (intersect_range_binary)",
    "whole frame, rasterised primary visibility (primary_hits)",
];

/// A/B of the traversals on one thread at `side`×`side` (the default camera scaled), interleaved
/// so that load drift hits all alike: CPU ms per frame for each of [`AB_MODES`].
fn ab(
    scene: &Scene,
    poses: &[Pose],
    side: u32,
    one_thread: &rayon::ThreadPool,
) -> [f64; AB_MODES.len()] {
    let camera = Camera::default_bronchoscope()
        .scaled(side, side)
        .expect("the default camera scales");
    let rays = bronchosim::camera::RayTable::new(&camera);
    let w = camera.width as usize;
    let h = camera.height as usize;
    let grid = PrimaryGrid::new(&rays.dirs_camera, w);
    let mut frame_hits = vec![None; w * h];
    let mut cast = |pose: &Pose, mode: usize| {
        let rot = glam::Mat3::from_quat(pose.rotation);
        if mode == 4 {
            let view = PrimaryView {
                origin_mm: pose.translation_mm,
                world_from_camera: rot,
                near_mm: camera.near_mm as f32,
                far_mm: camera.far_mm as f32,
            };
            one_thread.install(|| scene.bvh.primary_hits(&grid, &view, &mut frame_hits));
            return frame_hits.iter().flatten().map(|h| h.t_mm).sum::<f32>();
        }
        let mut sum = 0f32;
        for ty in (0..h).step_by(4) {
            for tx in (0..w).step_by(4) {
                let mut dirs = [Vec3::ZERO; 16];
                let mut lo = [0f32; 16];
                let mut hi = [0f32; 16];
                let mut n = 0;
                for y in ty..(ty + 4).min(h) {
                    for x in tx..(tx + 4).min(w) {
                        let d = rays.dirs_camera[y * w + x];
                        dirs[n] = rot * d;
                        lo[n] = camera.near_mm as f32 / d.z;
                        hi[n] = camera.far_mm as f32 / d.z;
                        n += 1;
                    }
                }
                let mut hits = [None; 16];
                let o = pose.translation_mm;
                let bvh = &scene.bvh;
                match mode {
                    0 => bvh.intersect_packet(o, &dirs[..n], &lo[..n], &hi[..n], &mut hits[..n]),
                    1 => bvh.intersect_packet_binary(
                        o,
                        &dirs[..n],
                        &lo[..n],
                        &hi[..n],
                        &mut hits[..n],
                    ),
                    2 => {
                        for j in 0..n {
                            hits[j] = bvh.intersect_range(o, dirs[j], lo[j], hi[j]);
                        }
                    }
                    _ => {
                        for j in 0..n {
                            hits[j] = bvh.intersect_range_binary(o, dirs[j], lo[j], hi[j]);
                        }
                    }
                }
                sum += hits.iter().flatten().map(|h| h.t_mm).sum::<f32>();
            }
        }
        sum
    };
    // Enough frames per round that a round lasts ≫ the 10 ms tick of small frames.
    let repeats = (65_536 / (w * h)).max(1);
    // `RENDER_AB_MODE=<k>` runs only mode `k` of [`AB_MODES`] (for a profile of one traversal).
    let only: Option<usize> = std::env::var("RENDER_AB_MODE")
        .ok()
        .and_then(|v| v.parse().ok());
    let mut cpu = [0f64; AB_MODES.len()];
    for round in 0..3 {
        for (b, slot) in cpu.iter_mut().enumerate() {
            if only.is_some_and(|k| k != b) {
                continue;
            }
            let t0 = thread_cpu_s();
            for _ in 0..repeats {
                for pose in poses {
                    black_box(cast(pose, b));
                }
            }
            if round > 0 {
                *slot += thread_cpu_s() - t0;
            }
        }
    }
    let frames = (2 * repeats * poses.len()) as f64;
    for (b, (slot, name)) in cpu.iter_mut().zip(AB_MODES).enumerate() {
        if only.is_some_and(|k| k != b) {
            continue;
        }
        *slot *= 1e3 / frames;
        eprintln!("A/B one thread {side}x{side}: {name}: {slot:.3} ms CPU per frame");
    }
    cpu
}

fn bench_render(c: &mut Criterion) {
    let (scene, tree) = scene();
    let poses = poses(&tree);
    if let Some(value) = std::env::var_os("RENDER_AB") {
        // `RENDER_AB=1` runs every size; `RENDER_AB=16` (or 32, 256) just that one.
        let sides: Vec<u32> = match value.to_str().and_then(|v| v.parse().ok()) {
            Some(side) if side > 1 => vec![side],
            _ => vec![16, 32, 256],
        };
        // `primary_hits` runs its strips on rayon: here on a pool whose one thread is this one,
        // so that they run here (and on this thread's CPU clock), like the other modes.
        let one_thread = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .use_current_thread()
            .build()
            .expect("a one-thread pool");
        for side in sides {
            ab(&scene, &poses, side, &one_thread);
        }
        return;
    }
    eprintln!(
        "scene: {} triangles, {} BVH nodes, depth {}",
        scene.mesh.triangle_count(),
        scene.bvh.nodes.len(),
        scene.bvh.depth
    );

    {
        let mut group = c.benchmark_group("build");
        group.sample_size(10);
        group.bench_function("bvh_build", |b| {
            b.iter(|| Bvh::new(black_box(&scene.mesh)).expect("the scene's mesh is valid"))
        });
        group.finish();
    }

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

    // Eight frames of a tracker's searches, one after the other, each call the next pose.
    let searches: Vec<Pose> = (0u64..)
        .zip(&poses)
        .flat_map(|(frame, base)| search_poses(base, frame))
        .collect();
    let mut j = 0usize;
    c.bench_function("fast_path_32_search", |b| {
        b.iter(|| {
            j = (j + 1) % searches.len();
            fast.render(&scene, &searches[j], &mut depth, Some(&mut ids))
                .expect("buffer sizes match");
            black_box((&depth, &ids));
        })
    });

    cpu_time_per_call("cpu_depth_256", 100, process_cpu_s, || {
        k = (k + 1) % poses.len();
        renderer.render_into(&scene, &poses[k], Channels::DEPTH, &mut frame);
        black_box(&frame.depth_mm);
    });
    cpu_time_per_call("fast_path_32", 3_000, thread_cpu_s, || {
        k = (k + 1) % poses.len();
        fast.render(&scene, &poses[k], &mut depth, Some(&mut ids))
            .expect("buffer sizes match");
        black_box((&depth, &ids));
    });
    cpu_time_per_call("fast_path_32_search", 3_000, thread_cpu_s, || {
        j = (j + 1) % searches.len();
        fast.render(&scene, &searches[j], &mut depth, Some(&mut ids))
            .expect("buffer sizes match");
        black_box((&depth, &ids));
    });
}

/// User + system time of the whole process so far, seconds (clock ticks of 10 ms).
fn process_cpu_s() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| {
        fields
            .get(i)
            .and_then(|f| f.parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    (ticks(11) + ticks(12)) / 100.0
}

/// On-CPU time of the calling thread so far, seconds (nanosecond resolution).
fn thread_cpu_s() -> f64 {
    let stat = std::fs::read_to_string("/proc/thread-self/schedstat").unwrap_or_default();
    stat.split_whitespace()
        .next()
        .and_then(|f| f.parse::<f64>().ok())
        .map_or(0.0, |ns| ns * 1e-9)
}

/// Prints wall and CPU time per call of `f` over `calls` calls (Linux only; 0 elsewhere).
fn cpu_time_per_call(name: &str, calls: u32, cpu_s: fn() -> f64, mut f: impl FnMut()) {
    let cpu0 = cpu_s();
    let wall0 = Instant::now();
    for _ in 0..calls {
        f();
    }
    let wall = wall0.elapsed().as_secs_f64();
    let cpu = cpu_s() - cpu0;
    eprintln!(
        "{name}: {:.3} ms wall, {:.3} ms CPU per call ({calls} calls)",
        wall * 1e3 / f64::from(calls),
        cpu * 1e3 / f64::from(calls)
    );
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30);
    targets = bench_render
}
criterion_main!(benches);
