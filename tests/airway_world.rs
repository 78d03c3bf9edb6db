//! The airway world end to end: seed → tree → mesh → files → loaded airway.
//!
//! Contract: the same seed gives byte-identical files; different seeds give different trees;
//! grown trees mesh to closed, oriented, 2-manifold surfaces with every centerline point well
//! inside the lumen. Meshes here use a coarser voxel than the default so that ten seeds stay
//! fast in debug builds; the default resolution is covered by `bronchosim grow` and the benches.

use bronchosim::airway::Airway;
use bronchosim::anatomy::{TreeParams, grow};
use bronchosim::mesh::{self, MeshParams, topology};

fn coarse() -> MeshParams {
    MeshParams {
        voxel_mm: 0.9,
        ..MeshParams::default()
    }
}

fn airway(seed: u64) -> Airway {
    let tree = grow(&TreeParams::adult(), seed).expect("adult preset grows");
    let mesh = mesh::build(&tree, &coarse()).expect("meshes");
    Airway::new(tree, mesh).expect("consistent airway")
}

fn files(dir: &std::path::Path) -> Vec<(String, Vec<u8>)> {
    let mut out: Vec<_> = std::fs::read_dir(dir)
        .expect("readable")
        .map(|e| {
            let p = e.expect("entry").path();
            let name = p.file_name().expect("name").to_string_lossy().into_owned();
            (name, std::fs::read(&p).expect("read"))
        })
        .collect();
    out.sort();
    out
}

#[test]
fn same_seed_same_bytes_and_exact_round_trip() {
    let a = tempfile::tempdir().expect("tempdir");
    let b = tempfile::tempdir().expect("tempdir");
    airway(11).save(a.path()).expect("save a");
    airway(11).save(b.path()).expect("save b");
    let fa = files(a.path());
    assert_eq!(
        fa.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>(),
        ["airway.glb", "airway.json", "airway.ply"]
    );
    assert_eq!(
        fa,
        files(b.path()),
        "same seed must give byte-identical files"
    );

    let loaded = Airway::load(a.path()).expect("load");
    let original = airway(11);
    assert_eq!(loaded.tree(), original.tree());
    assert_eq!(loaded.mesh(), original.mesh());

    let c = tempfile::tempdir().expect("tempdir");
    airway(12).save(c.path()).expect("save c");
    let fc = files(c.path());
    assert_ne!(
        fa[1].1, fc[1].1,
        "different seeds must give different trees"
    );
}

#[test]
fn grown_meshes_are_closed_manifolds_with_centerlines_inside() {
    for seed in 1..=10 {
        let a = airway(seed);
        let report = topology::check(a.mesh());
        assert!(report.is_valid(), "seed {seed}: {report:?}");
        // At this coarse voxel the thinnest distal twigs can pinch off into separate closed
        // pieces (seen on seed 2); each piece is still a closed manifold, which is the contract.
        for b in &a.tree().branches {
            for (p, r) in b.points_mm.iter().zip(&b.radii_mm) {
                let d = a.distance_to_wall_mm(*p).expect("wall distance");
                assert!(
                    d >= 0.6 * r - 0.5 * coarse().voxel_mm,
                    "seed {seed} branch {} point {p:?}: {d} mm from the wall, radius {r}",
                    b.id
                );
            }
        }
    }
}
