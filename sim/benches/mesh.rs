//! Meshing speed: `grow` + `mesh::build` of the adult preset (seed 7) at the default resolution
//! (issue 2 target: at most 2 s on the 2-core development machine), and `mesh::build` alone.
//!
//! Run with `cargo bench -p bronchosim --bench mesh`. The first lines printed give the mesh size
//! (triangles before and after simplification) for the report in `docs/benchmarks.md`.

use bronchosim::anatomy::{TreeParams, grow};
use bronchosim::mesh::{self, MeshParams};
use criterion::{Criterion, criterion_group, criterion_main};

fn mesh_adult(c: &mut Criterion) {
    let tree_params = TreeParams::adult();
    let mesh_params = MeshParams::default();
    let tree = grow(&tree_params, 7).expect("the adult preset grows");
    let (m, stats) = mesh::build_with_stats(&tree, &mesh_params).expect("the adult airway meshes");
    eprintln!(
        "adult seed 7: {} branches, {} triangles ({} from marching tetrahedra), {} vertices, \
         {} field evaluations in {} bricks",
        tree.branches.len(),
        m.triangle_count(),
        stats.extracted_triangles,
        m.vertex_count(),
        stats.evaluations,
        stats.bricks
    );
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

criterion_group!(benches, mesh_adult);
criterion_main!(benches);
