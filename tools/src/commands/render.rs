//! `bronchosim render`: one frame of an airway from a pose, every channel and its labels.

use std::path::PathBuf;

use anyhow::Context as _;
use bronchosim::airway::Airway;
use bronchosim::camera::Camera;
use bronchosim::images;
use bronchosim::labels::{LandmarkSet, frame_labels};
use bronchosim::pose::Pose;
use bronchosim::render::{
    Appearance, Channels, CpuRenderer, Frame, MucosaTexture, Scene, TextureParams,
};
use clap::{Args, ValueEnum};

use crate::exit::{Classify as _, CliResult};
use crate::output::Staged;

/// Which renderer draws the frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Backend {
    /// The CPU reference ray caster (always available).
    Cpu,
    /// The wgpu renderer (needs the `gpu` build feature and an adapter; falls back to the CPU
    /// renderer, saying so, when there is none).
    Gpu,
}

/// Arguments of `bronchosim render`.
#[derive(Args)]
pub struct RenderArgs {
    /// Airway folder written by `bronchosim grow` (airway.json + airway.ply).
    #[arg(long, value_name = "DIR")]
    pub airway: PathBuf,
    /// Camera pose world_from_camera as "tx ty tz qx qy qz qw" (LPS mm, unit quaternion, TUM
    /// order). Example: --pose "-8.7 -13.6 60 1 0 0 0" looks down the trachea towards the carina.
    #[arg(long, allow_hyphen_values = true)]
    pub pose: String,
    /// camera.json to render with (default: the real bronchoscope calibration at 256×256).
    #[arg(long, value_name = "FILE")]
    pub camera: Option<PathBuf>,
    /// Renderer backend.
    #[arg(long, value_enum, default_value_t = Backend::Cpu)]
    pub backend: Backend,
    /// Rescale the camera to this width, pixels, 16 to 8192 (the range of a scenario's
    /// `[camera]` and of camera.json; needs --height too).
    #[arg(long, requires = "height", value_parser = clap::value_parser!(u32).range(16..=8192))]
    pub width: Option<u32>,
    /// Rescale the camera to this height, pixels, 16 to 8192 (needs --width too).
    #[arg(long, requires = "width", value_parser = clap::value_parser!(u32).range(16..=8192))]
    pub height: Option<u32>,
    /// Output folder for rgb.png, depth.exr, normals.exr, ids.png, labels.json, camera.json.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Replace the files of a non-empty output folder.
    #[arg(long)]
    pub force: bool,
}

/// Runs `bronchosim render`.
pub fn run(args: &RenderArgs) -> CliResult {
    let pose: Pose = args.pose.parse().context("invalid --pose").bad_input()?;
    let mut camera = match &args.camera {
        Some(path) => Camera::load(path).context("--camera").bad_input()?,
        None => Camera::default_bronchoscope(),
    };
    if let (Some(w), Some(h)) = (args.width, args.height) {
        camera = camera
            .scaled(w, h)
            .and_then(|c| c.check_limits().map(|()| c))
            .context("--width/--height")
            .bad_input()?;
    }
    camera.validate().bad_input()?;
    let airway = Airway::load(&args.airway).bad_input()?;
    let texture = MucosaTexture::bake(airway.tree().seed, &TextureParams::default()).failed()?;
    let scene = Scene::of_airway(&airway, Appearance::default(), texture)
        .failed()?
        .with_cartilage_from_tree(airway.tree());
    if !scene.bvh.inside(pose.translation_mm) {
        return Err(anyhow::anyhow!(
            "--pose puts the camera at {:?} mm, outside the airway lumen of {}",
            pose.translation_mm.to_array(),
            args.airway.display()
        ))
        .bad_input();
    }
    let frame = render_frame(&camera, &scene, &pose, args.backend)?;
    let landmarks = LandmarkSet::new(airway.tree());
    let all = LandmarkSet::all_branches(airway.tree());
    let labels = frame_labels(
        airway.tree(),
        &landmarks,
        &all,
        &camera,
        &scene.bvh,
        &pose,
        airway.branch_at(pose.translation_mm),
    );

    let staged = Staged::new(&args.out, args.force).bad_input()?;
    let dir = staged.dir();
    images::write_rgb_png(&frame, &dir.join("rgb.png")).failed()?;
    images::write_depth_exr(&frame, &dir.join("depth.exr")).failed()?;
    images::write_normals_exr(&frame, &dir.join("normals.exr")).failed()?;
    images::write_ids_png(&frame, &dir.join("ids.png")).failed()?;
    let json = serde_json::to_string_pretty(&labels)
        .context("cannot serialise labels")
        .failed()?;
    std::fs::write(dir.join("labels.json"), json + "\n")
        .context("cannot write labels.json")
        .failed()?;
    camera.save(&dir.join("camera.json")).failed()?;
    let out = staged.commit().failed()?;
    let visible = labels.landmarks.iter().filter(|l| l.visible).count();
    println!(
        "rendered {}×{} in branch {} with {visible} visible landmarks -> {}",
        camera.width,
        camera.height,
        labels.branch.as_deref().unwrap_or("(none)"),
        out.display()
    );
    Ok(())
}

fn render_frame(camera: &Camera, scene: &Scene, pose: &Pose, backend: Backend) -> CliResult<Frame> {
    if backend == Backend::Gpu {
        #[cfg(feature = "gpu")]
        match render_gpu(camera, scene, pose) {
            Ok(frame) => return Ok(frame),
            Err(e) => eprintln!("warning: GPU renderer unavailable ({e}); using the CPU renderer"),
        }
        #[cfg(not(feature = "gpu"))]
        eprintln!(
            "warning: this bronchosim was built without the `gpu` feature; using the CPU renderer"
        );
    }
    let renderer = CpuRenderer::new(camera).bad_input()?;
    Ok(renderer.render(scene, pose, Channels::ALL))
}

#[cfg(feature = "gpu")]
fn render_gpu(
    camera: &Camera,
    scene: &Scene,
    pose: &Pose,
) -> Result<Frame, bronchosim::gpu::GpuError> {
    use bronchosim::gpu::{GpuContext, GpuRenderer, GpuScene};
    let context = GpuContext::new()?;
    let gpu_scene = GpuScene::new(&context, scene)?;
    let mut renderer = GpuRenderer::new(&context, &gpu_scene, camera)?;
    renderer.render(pose, Channels::ALL)
}
