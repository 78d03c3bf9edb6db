//! Meshing speed: `grow` + `mesh::build` of the adult preset (seed 7) at the default resolution
//! (issue 2 target: at most 2 s on the 2-core development machine), and `mesh::build` alone.
//!
//! Run with `cargo bench -p bronchosim --bench mesh`. The first lines printed give the mesh size
//! (triangles before and after simplification) for the report in `docs/benchmarks.md`.
//!
//! With `MESH_BENCH_ONCE=N` set, the binary instead runs `grow + build` N times and exits, for
//! CPU-time measurements (`perf stat -e task-clock`, `/usr/bin/time -v`) without criterion's
//! warm-up and sampling: `MESH_BENCH_ONCE=5 target/release/deps/mesh-<hash> --bench`;
//! `MESH_BENCH_VOXEL_MM=0.375` then overrides the voxel, to compare resolutions.

use bronchosim::anatomy::{TreeParams, grow};
use bronchosim::mesh::{self, MeshParams};
use criterion::{Criterion, criterion_group};

fn mesh_adult(c: &mut Criterion) {
    let tree_params = TreeParams::adult();
    let mesh_params = MeshParams::default();
    let tree = grow(&tree_params, 7).expect("the adult preset grows");
    let (m, stats) = mesh::build_with_stats(&tree, &mesh_params).expect("the adult airway meshes");
    report(&tree, &m, &stats);
    let mut group = c.benchmark_group("mesh");
    group.sample_size(10);
    group.bench_function("grow + build adult seed 7", |b| {
        b.iter(|| {
            let tree = grow(std::hint::black_box(&tree_params), 7).expect("grows");
            mesh::build(&tree, std::hint::black_box(&mesh_params)).expect("meshes")
        })
    });
    group.bench_function("build adult seed 7", |b| {
        b.iter(|| mesh::build(std::hint::black_box(&tree), &mesh_params).expect("meshes"))
    });
    group.finish();
}

fn report(tree: &bronchosim::anatomy::AirwayTree, m: &mesh::TriMesh, stats: &mesh::MeshStats) {
    eprintln!(
        "adult seed 7: {} branches, {} triangles ({} extracted), {} vertices, \
         {} field evaluations in {} bricks",
        tree.branches.len(),
        m.triangle_count(),
        stats.extracted_triangles,
        m.vertex_count(),
        stats.evaluations,
        stats.bricks
    );
}

criterion_group!(benches, mesh_adult);

fn main() {
    if let Some(n) = std::env::var("MESH_BENCH_ONCE")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
    {
        let tree_params = TreeParams::adult();
        let mut mesh_params = MeshParams::default();
        if let Some(v) = std::env::var("MESH_BENCH_VOXEL_MM")
            .ok()
            .and_then(|v| v.parse::<f32>().ok())
        {
            mesh_params.voxel_mm = v;
        }
        for i in 0..n {
            let t0 = std::time::Instant::now();
            let tree = grow(&tree_params, 7).expect("the adult preset grows");
            let (m, stats) =
                mesh::build_with_stats(&tree, &mesh_params).expect("the adult airway meshes");
            let wall_s = t0.elapsed().as_secs_f64();
            if i == 0 {
                report(&tree, &m, &stats);
            }
            eprintln!("run {i}: grow + build {wall_s:.3} s wall");
        }
        return;
    }
    benches();
    Criterion::default().configure_from_args().final_summary();
}
