//! `Airway::nearest_centerline` and the other airway queries on a grown adult airway (target
//! for `nearest_centerline`: well under 1 µs).
//!
//! The airway is `grow(adult, seed 7)` meshed with the default `MeshParams`. Queries are seeded
//! points inside the lumens (what the tracker and the flights ask) and anywhere in the mesh's
//! bounding box. Besides criterion's wall-clock figures, the bench prints on-CPU time per call
//! (from `/proc/thread-self/schedstat`), which a shared, overloaded machine inflates far less,
//! and a brute-force scan of every segment as a machine-independent reference.
//!
//! Run: `cargo bench -p bronchosim --bench airway`

use std::hint::black_box;

use bronchosim::airway::Airway;
use bronchosim::anatomy::{TreeParams, grow};
use bronchosim::mesh::{MeshParams, build};
use bronchosim::seed::stream;
use criterion::{Criterion, criterion_group, criterion_main};
use glam::Vec3;
use rand::Rng;

fn bench(c: &mut Criterion) {
    let tree = grow(&TreeParams::adult(), 7).expect("the adult preset grows");
    let mesh = build(&tree, &MeshParams::default()).expect("the grown tree meshes");
    let segments: usize = tree.branches.iter().map(|b| b.points_mm.len() - 1).sum();
    eprintln!(
        "bench airway: {} branches, {segments} centerline segments, {} triangles",
        tree.branches.len(),
        mesh.triangle_count()
    );
    let airway = Airway::new(tree, mesh).expect("grown airways are valid");
    let tree = airway.tree();
    let mut rng = stream(7, "bench.airway.points", 0);
    // Within half a radius of a random centerline point: inside the lumen.
    let inside: Vec<Vec3> = (0..4096)
        .map(|_| {
            let b = &tree.branches[rng.random_range(0..tree.branches.len())];
            let k = rng.random_range(0..b.points_mm.len() - 1);
            let f: f32 = rng.random();
            let p = b.points_mm[k].lerp(b.points_mm[k + 1], f);
            let offset = Vec3::new(rng.random(), rng.random(), rng.random()) - Vec3::splat(0.5);
            p + offset * b.radii_mm[k]
        })
        .collect();
    let (lo, hi) = airway.mesh().bounds_mm().expect("the mesh has vertices");
    let anywhere: Vec<Vec3> = (0..4096)
        .map(|_| lo + (hi - lo) * Vec3::new(rng.random(), rng.random(), rng.random()))
        .collect();

    let mut group = c.benchmark_group("airway");
    for (label, points) in [("inside lumen", &inside), ("bounding box", &anywhere)] {
        let mut i = 0;
        group.bench_function(format!("nearest_centerline/{label}"), |b| {
            b.iter(|| {
                i = (i + 1) % points.len();
                black_box(airway.nearest_centerline(black_box(points[i])))
            })
        });
    }
    let mut i = 0;
    group.bench_function("branch_at/inside lumen", |b| {
        b.iter(|| {
            i = (i + 1) % inside.len();
            black_box(airway.branch_at(black_box(inside[i])))
        })
    });
    let mut i = 0;
    group.bench_function("inside/inside lumen", |b| {
        b.iter(|| {
            i = (i + 1) % inside.len();
            black_box(airway.inside(black_box(inside[i])))
        })
    });
    let mut i = 0;
    group.bench_function("distance_to_wall_mm/inside lumen", |b| {
        b.iter(|| {
            i = (i + 1) % inside.len();
            black_box(airway.distance_to_wall_mm(black_box(inside[i])))
        })
    });
    group.finish();

    // Criterion measures wall time, which a shared, overloaded machine inflates by the load
    // factor. Also print on-CPU time per call from the kernel's schedstat (Linux only).
    let mut i = 0;
    cpu_time_per_call("nearest_centerline/inside lumen", 2_000_000, || {
        i = (i + 1) % inside.len();
        black_box(airway.nearest_centerline(black_box(inside[i])));
    });
    let mut i = 0;
    cpu_time_per_call("nearest_centerline/bounding box", 2_000_000, || {
        i = (i + 1) % anywhere.len();
        black_box(airway.nearest_centerline(black_box(anywhere[i])));
    });
    // Reference: a brute-force scan of every segment, the same arithmetic per segment.
    let segments: Vec<(Vec3, Vec3)> = tree
        .branches
        .iter()
        .flat_map(|b| b.points_mm.windows(2).map(|w| (w[0], w[1] - w[0])))
        .collect();
    let mut i = 0;
    cpu_time_per_call("brute force scan/inside lumen", 2_000, || {
        i = (i + 1) % inside.len();
        let p = black_box(inside[i]);
        let mut best = f32::INFINITY;
        for &(a, d) in &segments {
            let t = ((p - a).dot(d) / d.length_squared().max(f32::MIN_POSITIVE)).clamp(0.0, 1.0);
            best = best.min((p - (a + d * t)).length_squared());
        }
        black_box(best);
    });
    let mut i = 0;
    cpu_time_per_call("branch_at/inside lumen", 2_000_000, || {
        i = (i + 1) % inside.len();
        black_box(airway.branch_at(black_box(inside[i])));
    });
}

/// This thread's on-CPU time in nanoseconds (first field of `/proc/thread-self/schedstat`).
fn thread_cpu_ns() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    text.split_whitespace().next()?.parse().ok()
}

/// Prints the on-CPU and wall nanoseconds per call of `f` over `calls` calls.
fn cpu_time_per_call(label: &str, calls: u32, mut f: impl FnMut()) {
    let (Some(cpu0), wall0) = (thread_cpu_ns(), std::time::Instant::now()) else {
        eprintln!("{label}: no /proc/thread-self/schedstat; on-CPU time not measured");
        return;
    };
    for _ in 0..calls {
        f();
    }
    let wall_ns = wall0.elapsed().as_nanos() as f64;
    let cpu1 = thread_cpu_ns().unwrap_or(cpu0);
    eprintln!(
        "{label}: {:.0} ns on-CPU, {:.0} ns wall per call ({calls} calls)",
        (cpu1 - cpu0) as f64 / f64::from(calls),
        wall_ns / f64::from(calls)
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);
