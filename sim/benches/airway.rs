//! `Airway::nearest_centerline` and `branch_at` on an adult-sized tree (target: well under 1 µs).
//!
//! The tree is a deterministic Kitaoka-style bifurcating tree built here (diameter exponent 2.8,
//! length 3 × diameter, branching angles 25–45°, branching planes turned 90°, down to 2 mm),
//! so the bench does not depend on growth details: about the branch count and spatial spread
//! of a grown adult tree. Queries are seeded points: inside the lumens (what the tracker and the
//! flights ask) and anywhere in the tree's bounding box.
//!
//! Run: `cargo bench -p bronchosim --bench airway`

use std::hint::black_box;

use bronchosim::airway::Airway;
use bronchosim::anatomy::{AirwayTree, Branch, BranchId, TreeParams};
use bronchosim::mesh::TriMesh;
use bronchosim::seed::stream;
use criterion::{Criterion, criterion_group, criterion_main};
use glam::{Quat, Vec3};
use rand::Rng;

/// Appends `count` points along a gently bent path from `start` in direction `dir`.
fn centerline(start: Vec3, dir: Vec3, length_mm: f32, bend: Vec3, count: usize) -> Vec<Vec3> {
    (0..count)
        .map(|k| {
            let f = k as f32 / (count - 1) as f32;
            start
                + dir * (length_mm * f)
                + bend * (length_mm * 0.03 * (std::f32::consts::PI * f).sin())
        })
        .collect()
}

fn bifurcating_tree(seed: u64) -> AirwayTree {
    let mut rng = stream(seed, "bench.airway.tree", 0);
    let mut branches: Vec<Branch> = Vec::new();
    // (parent, start, direction, plane normal, diameter, generation)
    let mut queue = vec![(
        None,
        Vec3::new(0.0, 0.0, 110.0),
        Vec3::NEG_Z,
        Vec3::X,
        18.0_f32,
        0_u32,
    )];
    while let Some((parent, start, dir, plane, diameter, generation)) = queue.pop() {
        let id = branches.len() as BranchId;
        let length = if generation == 0 {
            110.0
        } else {
            3.0 * diameter
        };
        let points = centerline(start, dir, length, plane, 6);
        let end = points[5];
        let radius = diameter / 2.0;
        branches.push(Branch {
            id,
            name: (generation <= 3).then(|| format!("G{generation}-{id}")),
            parent,
            children: Vec::new(),
            generation,
            horsfield_order: 1,
            lobe: None,
            radii_mm: (0..6).map(|k| radius * (1.0 - 0.02 * k as f32)).collect(),
            points_mm: points,
        });
        if let Some(p) = parent {
            branches[p as usize].children.push(id);
        }
        // Flow split r in [0.3, 0.5]: d_i = d (r_i)^(1/n).
        let r: f32 = rng.random_range(0.3..0.5);
        for share in [r, 1.0 - r] {
            let d = diameter * share.powf(1.0 / 2.8);
            if d < 2.0 || generation >= 22 {
                continue;
            }
            let angle: f32 = rng.random_range(25.0_f32..45.0).to_radians();
            let sign = if share < 0.5 { 1.0 } else { -1.0 };
            let child_dir = Quat::from_axis_angle(plane, sign * angle) * dir;
            let child_plane = Quat::from_axis_angle(child_dir, std::f32::consts::FRAC_PI_2) * plane;
            queue.push((
                Some(id),
                end,
                child_dir.normalize(),
                child_plane.normalize(),
                d,
                generation + 1,
            ));
        }
    }
    // Ids must be parents-first with children ordered; the queue is depth-first, which is.
    for i in (0..branches.len()).rev() {
        let order = branches[i]
            .children
            .iter()
            .map(|&c| branches[c as usize].horsfield_order)
            .max()
            .map_or(1, |m| m + 1);
        branches[i].horsfield_order = order;
    }
    AirwayTree {
        seed,
        params: TreeParams::adult(),
        branches,
    }
}

fn bench(c: &mut Criterion) {
    let tree = bifurcating_tree(7);
    let segments: usize = tree.branches.iter().map(|b| b.points_mm.len() - 1).sum();
    eprintln!(
        "bench tree: {} branches, {segments} centerline segments",
        tree.branches.len()
    );
    let airway = Airway::new(tree, TriMesh::default()).expect("bench tree is valid");
    let tree = airway.tree();
    let mut rng = stream(7, "bench.airway.points", 0);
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
    let (lo, hi) = tree
        .branches
        .iter()
        .flat_map(|b| &b.points_mm)
        .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(*p), hi.max(*p))
        });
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
    cpu_time_per_call("brute force scan/inside lumen", 20_000, || {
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
