//! Shared fixtures: one coarse grown airway saved to a folder, and small scenarios that fly it,
//! so that end-to-end tests take seconds instead of meshing an adult airway at full resolution.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use bronchosim::airway::Airway;
use bronchosim::anatomy::{TreeParams, grow};
use bronchosim::mesh::{MeshParams, build};

/// Seed of the fixture patient.
pub const SEED: u64 = 3;

/// The folder of a grown adult airway (seed [`SEED`]) meshed at a coarse 0.9 mm voxel, written
/// once per test process.
pub fn airway_dir() -> &'static Path {
    static DIR: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    let (_, path) = DIR.get_or_init(|| {
        let dir = tempfile::tempdir().expect("tempdir");
        let tree = grow(&TreeParams::adult(), SEED).expect("grow");
        let params = MeshParams {
            voxel_mm: 0.9,
            ..MeshParams::default()
        };
        let mesh = build(&tree, &params).expect("mesh");
        let airway = Airway::new(tree, mesh).expect("airway");
        let path = dir.path().join("airway");
        airway.save(&path).expect("save");
        (dir, path)
    });
    path
}

/// The fixture airway, loaded.
pub fn airway() -> &'static Airway {
    static AIRWAY: OnceLock<Airway> = OnceLock::new();
    AIRWAY.get_or_init(|| Airway::load(airway_dir()).expect("load fixture airway"))
}

/// A small generation scenario over the fixture airway: 64×64, `frames` frames along
/// Trachea → RMB → RIB, a blurred exposure and one event of each of several artifact kinds.
pub fn generation_scenario(frames: u32) -> String {
    format!(
        r#"schema = 1

[scenario]
name = "fixture"
seed = {SEED}

[airway]
path = "{airway}"

[camera]
width = 64
height = 64

[flight]
kind = "route"
route = ["Trachea", "RMB", "RIB"]
start_mm = 60.0
insertion_speed_mm_per_s = 15.0
frames = {frames}

[[artifacts]]
kind = "bubbles"
start_s = 0.2
duration_s = 0.4
intensity = 0.8

[[artifacts]]
kind = "mucus"
start_s = 0.7
duration_s = 0.3
intensity = 0.7
region = [0.0, 0.0, 0.5, 0.5]

[[artifacts]]
kind = "motion_blur"
start_s = 1.0
duration_s = 0.3
intensity = 1.0

[[artifacts]]
kind = "noise"
start_s = 0.0
duration_s = 1.5
intensity = 0.2

[render]
shutter_s = 0.02
subframes = 3

[output]
shard_chunk_frames = 5
"#,
        airway = airway_dir().display()
    )
}

/// Reads every file of a folder (relative path, bytes), sorted, for byte-for-byte comparisons.
pub fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<(String, Vec<u8>)>) {
        for entry in std::fs::read_dir(dir).expect("read_dir") {
            let path = entry.expect("entry").path();
            if path.is_dir() {
                walk(root, &path, out);
            } else {
                let rel = path
                    .strip_prefix(root)
                    .expect("inside")
                    .to_string_lossy()
                    .into_owned();
                out.push((rel, std::fs::read(&path).expect("read")));
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out);
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}
