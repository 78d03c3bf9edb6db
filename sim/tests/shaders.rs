//! Every WGSL shader of the wgpu renderer parses and validates with naga, in plain `cargo test`:
//! no GPU and no `gpu` feature needed, so a broken shader fails CI on every machine, not only on
//! the ones that happen to open a device.

use std::path::Path;

/// The shaders, by file name, exactly as the renderer embeds them.
const SHADERS: &[(&str, &str)] = &[(
    "render.wgsl",
    include_str!("../src/gpu/shaders/render.wgsl"),
)];

fn validate(name: &str, source: &str) -> Result<naga::valid::ModuleInfo, String> {
    let module = naga::front::wgsl::parse_str(source)
        .map_err(|e| e.emit_to_string_with_path(source, name))?;
    naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::all(),
    )
    .validate(&module)
    .map_err(|e| e.emit_to_string_with_path(source, name))
}

#[test]
fn every_shader_validates_with_naga() {
    for (name, source) in SHADERS {
        if let Err(report) = validate(name, source) {
            panic!("{name} does not validate:\n{report}");
        }
    }
}

#[test]
fn every_shader_file_is_listed() {
    // A new `.wgsl` file must be added to SHADERS, or it would escape validation.
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("src/gpu/shaders");
    let mut on_disk: Vec<String> = std::fs::read_dir(&dir)
        .expect("the shader folder exists")
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".wgsl"))
        .collect();
    on_disk.sort();
    let mut listed: Vec<String> = SHADERS.iter().map(|(n, _)| (*n).to_owned()).collect();
    listed.sort();
    assert_eq!(
        on_disk, listed,
        "shader files on disk vs. SHADERS in tests/shaders.rs"
    );
}

#[test]
fn a_broken_shader_is_rejected() {
    // The validator is really run: an out-of-type assignment must be caught.
    let broken = "@compute @workgroup_size(1) fn main() { var x: f32 = 1u; }";
    assert!(validate("broken.wgsl", broken).is_err());
}
