//! Shared fixtures: one coarse grown airway saved to a folder, and small scenarios that fly it,
//! so that end-to-end tests take seconds instead of meshing an adult airway at full resolution.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use bronchosim::airway::Airway;
use bronchosim::anatomy::{TreeParams, grow};
use bronchosim::mesh::{MeshParams, build};

/// Seed of the fixture patient.
pub const SEED: u64 = 3;

/// The folder of a grown adult airway (seed [`SEED`]) meshed at a coarse 0.9 mm voxel. It is
/// written once into the system's temporary folder under a name fixed by the seed and the
/// bronchosim version, so that every test process (a test may re-run its own binary as a child)
/// sees the same path, and scenarios that name it are the same scenario. The files are
/// deterministic, so processes racing to write it write the same bytes; each renames a complete
/// folder into place.
pub fn airway_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!(
            "bronchosim-tests-airway-seed{SEED}-v{}",
            env!("CARGO_PKG_VERSION")
        ));
        if Airway::load(&dir).is_ok() {
            return dir;
        }
        let tree = grow(&TreeParams::adult(), SEED).expect("grow");
        let params = MeshParams {
            voxel_mm: 0.9,
            ..MeshParams::default()
        };
        let mesh = build(&tree, &params).expect("mesh");
        let airway = Airway::new(tree, mesh).expect("airway");
        let staging = dir.with_extension(format!("partial-{}", std::process::id()));
        airway.save(&staging).expect("save");
        if std::fs::rename(&staging, &dir).is_err() {
            // Another process got there first with the same files.
            let _ = std::fs::remove_dir_all(&staging);
        }
        dir
    })
}

/// When the bubble event of [`generation_scenario`] is on: `(start_s, duration_s)`.
pub fn bubble_window(frames: u32) -> (f64, f64) {
    let duration_s = f64::from(frames) / 15.0;
    (0.15 * duration_s, 0.3 * duration_s)
}

/// A small generation scenario over the fixture airway: 64×64, `frames` frames at 15 fps along
/// Trachea → RMB → RIB from near the main carina, a blurred exposure and events of several
/// artifact kinds at fixed shares of the flight.
pub fn generation_scenario(frames: u32) -> String {
    let duration_s = f64::from(frames) / 15.0;
    let (bubble_start, bubble_len) = bubble_window(frames);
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
start_mm = 100.0
insertion_speed_mm_per_s = 20.0
frames = {frames}

[[artifacts]]
kind = "bubbles"
start_s = {bubble_start}
duration_s = {bubble_len}
intensity = 0.8

[[artifacts]]
kind = "mucus"
start_s = {mucus_start}
duration_s = {mucus_len}
intensity = 0.7
region = [0.0, 0.0, 0.5, 0.5]

[[artifacts]]
kind = "motion_blur"
start_s = {blur_start}
duration_s = {blur_len}
intensity = 1.0

[[artifacts]]
kind = "noise"
start_s = 0.0
duration_s = {noise_len}
intensity = 0.2

[render]
shutter_s = 0.02
subframes = 3

[output]
shard_chunk_frames = 5
"#,
        airway = airway_dir().display(),
        mucus_start = 0.45 * duration_s,
        mucus_len = 0.2 * duration_s,
        blur_start = 0.7 * duration_s,
        blur_len = 0.2 * duration_s,
        noise_len = 0.9 * duration_s,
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
