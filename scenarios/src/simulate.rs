//! One simulated frame of a scenario: the patient's world (airway, scene, flight, artifact
//! timeline) and the frame it shows at a time — clean render with every channel, the exposure's
//! sub-frames averaged into motion blur, the artifacts, the ground-truth labels. The training-set
//! generator encodes these; the closed-loop runner turns them into cues.

use std::path::Path;
#[cfg(feature = "gpu")]
use std::sync::Mutex;

use bronchosim::airway::{Airway, AirwayError};
use bronchosim::anatomy::{BranchId, grow};
use bronchosim::artifacts::{
    self, ArtifactError, ArtifactInput, ArtifactKind, ArtifactSchedule, DegradedThresholds,
};
use bronchosim::camera::{Camera, RayTable};
use bronchosim::flight::{self, Flight, FlightError, FlightSample};
use bronchosim::labels::{FrameLabels, LandmarkSet, frame_labels};
use bronchosim::mesh::{self, MeshParams};
use bronchosim::pose::Pose;
use bronchosim::render::{
    Appearance, Channels, CpuRenderer, Frame, MucosaTexture, RenderError, Scene, TextureParams,
};
use bronchosim::seed::stable_hash;

use crate::airway::AirwaySource;
use crate::render::{Backend, RenderSpec, SubframeSource};
use crate::{Problem, Scenario};

/// Why a scenario could not be simulated.
#[derive(Debug, thiserror::Error)]
pub enum SimulateError {
    /// The scenario is not allowed.
    #[error("scenario: {0}")]
    Scenario(#[from] Problem),
    /// The airway could not be loaded or built.
    #[error("airway: {0}")]
    Airway(#[from] AirwayError),
    /// The flight does not fit this airway (a route name it lacks, names out of order).
    #[error("flight: {0}")]
    Flight(#[from] FlightError),
    /// The artifact timeline is not allowed.
    #[error("artifacts: {0}")]
    Artifacts(#[from] ArtifactError),
    /// The renderer failed.
    #[error("render: {0}")]
    Render(String),
}

impl SimulateError {
    /// Whether the error is the user's input (scenario, airway folder, route): exit code 2.
    pub fn is_bad_input(&self) -> bool {
        match self {
            SimulateError::Scenario(_) | SimulateError::Flight(_) | SimulateError::Artifacts(_) => {
                true
            }
            SimulateError::Airway(e) => !matches!(e, AirwayError::Io { .. }),
            SimulateError::Render(_) => false,
        }
    }
}

impl From<RenderError> for SimulateError {
    fn from(e: RenderError) -> Self {
        SimulateError::Render(e.to_string())
    }
}

/// The seed of patient `patient` of a scenario: the scenario seed itself for a one-patient
/// scenario, so that a patient's dataset does not depend on how many were asked for otherwise.
pub fn patient_seed(scenario_seed: u64, patients: u32, patient: usize) -> u64 {
    if patients == 1 {
        scenario_seed
    } else {
        stable_hash(scenario_seed, "scenario.patient", patient as u64)
    }
}

/// Everything about one patient that every frame needs.
pub struct PatientWorld {
    /// The patient's seed.
    pub seed: u64,
    /// The airway.
    pub airway: Airway,
    /// The render scene over its mesh.
    pub scene: Scene,
    /// The camera.
    pub camera: Camera,
    /// The planned flight.
    pub flight: Flight,
    /// The resolved artifact timeline.
    pub schedule: ArtifactSchedule,
    /// Landmarks of the named branches (the paper's landmarks).
    pub landmarks: LandmarkSet,
    /// Landmarks of every branch (for the visible-branch set).
    pub all_branches: LandmarkSet,
}

impl PatientWorld {
    /// Builds patient `patient` of `scenario`: airway (grown from the patient seed, or loaded),
    /// scene, flight, artifact timeline.
    pub fn build(
        scenario: &Scenario,
        patient: usize,
        scenario_dir: &Path,
    ) -> Result<PatientWorld, SimulateError> {
        let seed = patient_seed(scenario.scenario.seed, scenario.scenario.patients, patient);
        let camera = scenario.camera()?;
        let airway = match scenario.airway_source()? {
            AirwaySource::Grow(params) => {
                let tree = grow(&params, seed).map_err(|e| {
                    SimulateError::Scenario(Problem::OutOfRange {
                        field: "airway".to_owned(),
                        value: "these tree parameters".to_owned(),
                        allowed: e.to_string(),
                    })
                })?;
                let mesh = mesh::build(&tree, &MeshParams::default()).map_err(|e| {
                    SimulateError::Render(format!("meshing the airway failed: {e}"))
                })?;
                Airway::new(tree, mesh)?
            }
            AirwaySource::Folder(path) => {
                let dir = if path.is_absolute() {
                    path
                } else {
                    scenario_dir.join(path)
                };
                Airway::load(&dir)?
            }
        };
        let texture = MucosaTexture::bake(seed, &TextureParams::default())?;
        let scene = Scene::of_airway(&airway, Appearance::default(), texture)?
            .with_cartilage_from_tree(airway.tree());
        let flight = flight::plan(&airway, &scenario.flight, camera.fps, seed)?;
        let schedule = ArtifactSchedule::new(&scenario.artifacts, flight.duration_s(), seed)?;
        let landmarks = LandmarkSet::new(airway.tree());
        let all_branches = LandmarkSet::all_branches(airway.tree());
        Ok(PatientWorld {
            seed,
            airway,
            scene,
            camera,
            flight,
            schedule,
            landmarks,
            all_branches,
        })
    }

    /// The anatomical name of branch `id`, if it has one.
    pub fn branch_name(&self, id: BranchId) -> Option<String> {
        self.airway
            .tree()
            .branches
            .get(id as usize)
            .and_then(|b| b.name.clone())
    }

    /// The exposure's sub-frame poses for frame `index` (empty for a sharp frame): `subframes`
    /// poses evenly spread over the shutter time, centred on the frame time (an odd count puts
    /// the middle one at the frame time itself).
    pub fn subframe_poses(&self, index: usize, base_shutter_s: f64, subframes: u32) -> Vec<Pose> {
        let t = self.flight.frame_time_s(index);
        let shutter = self
            .schedule
            .shutter_s(t, base_shutter_s, self.flight.fps());
        if shutter <= 0.0 || subframes < 2 {
            return Vec::new();
        }
        (0..subframes)
            .map(|k| {
                let f = f64::from(k) / f64::from(subframes - 1) - 0.5;
                self.flight.sample(t + f * shutter).world_from_camera
            })
            .collect()
    }
}

/// Renders frames: the CPU reference ray caster, or the wgpu renderer behind a lock.
pub enum Renderer {
    /// The CPU reference ray caster.
    Cpu(CpuRenderer),
    /// The wgpu renderer; one frame batch at a time. The camera's rays sit beside it, for the
    /// warped sub-frames, so that reading them needs no lock.
    #[cfg(feature = "gpu")]
    Gpu(Box<Mutex<bronchosim::gpu::GpuRenderer>>, RayTable),
}

impl Renderer {
    /// A renderer of `backend` for the world's camera and scene; with the CPU renderer and the
    /// reason instead when the GPU one is asked for and unavailable.
    pub fn new(
        backend: Backend,
        world: &PatientWorld,
    ) -> Result<(Renderer, Backend, Option<String>), SimulateError> {
        if backend == Backend::Gpu {
            #[cfg(feature = "gpu")]
            {
                use bronchosim::gpu::{GpuContext, GpuRenderer, GpuScene};
                let gpu = GpuContext::new().and_then(|ctx| {
                    let scene = GpuScene::new(&ctx, &world.scene)?;
                    GpuRenderer::new(&ctx, &scene, &world.camera)
                });
                match gpu {
                    Ok(r) => {
                        let rays = r.rays().clone();
                        return Ok((
                            Renderer::Gpu(Box::new(Mutex::new(r)), rays),
                            Backend::Gpu,
                            None,
                        ));
                    }
                    Err(e) => {
                        let cpu = CpuRenderer::new(&world.camera)?;
                        return Ok((Renderer::Cpu(cpu), Backend::Cpu, Some(e.to_string())));
                    }
                }
            }
            #[cfg(not(feature = "gpu"))]
            {
                let cpu = CpuRenderer::new(&world.camera)?;
                return Ok((
                    Renderer::Cpu(cpu),
                    Backend::Cpu,
                    Some("this build has no `gpu` feature".to_owned()),
                ));
            }
        }
        Ok((
            Renderer::Cpu(CpuRenderer::new(&world.camera)?),
            Backend::Cpu,
            None,
        ))
    }

    /// One unit ray per pixel of the camera it renders with.
    pub fn rays(&self) -> &RayTable {
        match self {
            Renderer::Cpu(r) => r.rays(),
            #[cfg(feature = "gpu")]
            Renderer::Gpu(_, rays) => rays,
        }
    }

    /// Renders the poses in order.
    pub fn render(
        &self,
        world: &PatientWorld,
        poses: &[Pose],
        channels: Channels,
    ) -> Result<Vec<Frame>, SimulateError> {
        match self {
            Renderer::Cpu(r) => Ok(poses
                .iter()
                .map(|p| r.render(&world.scene, p, channels))
                .collect()),
            #[cfg(feature = "gpu")]
            Renderer::Gpu(r, _) => {
                let mut r = r.lock().map_err(|_| {
                    SimulateError::Render("the GPU renderer's lock is poisoned".into())
                })?;
                r.render_batch(poses, channels)
                    .map_err(|e| SimulateError::Render(e.to_string()))
            }
        }
    }
}

/// Colour only, for the sub-frames of an exposure.
const RGB_ONLY: Channels = Channels {
    rgb: true,
    normals: false,
    branch_ids: false,
};

/// One simulated frame: what the camera saw and everything true about it.
#[derive(Clone, Debug)]
pub struct SimFrame {
    /// Frame number.
    pub index: usize,
    /// The flight's state at the frame time (true pose, branch, wall contact).
    pub sample: FlightSample,
    /// The sharp render without artifacts, every channel.
    pub clean: Frame,
    /// The frame as the camera delivers it: blur and artifacts, interleaved sRGB.
    pub rgb: Vec<u8>,
    /// Per-pixel artifact bits ([`ArtifactKind::mask_bit`]).
    pub mask: Vec<u16>,
    /// Artifact classes active in the frame.
    pub kinds: Vec<ArtifactKind>,
    /// Projected motion over the exposure, pixels.
    pub blur_px: f32,
    /// Whether the frame counts as degraded.
    pub degraded: bool,
    /// Ground-truth labels at the true pose.
    pub labels: FrameLabels,
    /// Where this frame's time went.
    pub times: StageTimes,
}

/// CPU time of each stage of simulating a frame, milliseconds (summed over frames by the
/// generator to say where the time goes).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageTimes {
    /// Rendering the clean frame, every channel.
    pub render_ms: f64,
    /// Making (warping or rendering) and averaging the exposure's sub-frames, and measuring the
    /// blur.
    pub blur_ms: f64,
    /// Applying the artifacts.
    pub artifacts_ms: f64,
    /// Ground-truth labels (landmark visibility by ray casting).
    pub labels_ms: f64,
    /// Encoding the images (generator only).
    pub encode_ms: f64,
    /// Writing the files (generator only).
    pub write_ms: f64,
}

impl StageTimes {
    /// Adds another frame's times.
    pub fn add(&mut self, other: &StageTimes) {
        self.render_ms += other.render_ms;
        self.blur_ms += other.blur_ms;
        self.artifacts_ms += other.artifacts_ms;
        self.labels_ms += other.labels_ms;
        self.encode_ms += other.encode_ms;
        self.write_ms += other.write_ms;
    }
}

fn ms_since(t: std::time::Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// The blurred exposure: the sub-frames at `subposes`, made as `source` says, averaged in
/// linear light, in order. A sub-frame at `pose`, the frame's own (the middle one of an odd
/// count), is `clean`'s colour. Rendered sub-frames are colour only; warped ones are `clean`
/// reprojected through its depth ([`artifacts::warp_exposure`]).
pub fn accumulate_exposure(
    world: &PatientWorld,
    renderer: &Renderer,
    clean: &Frame,
    pose: &Pose,
    subposes: &[Pose],
    source: SubframeSource,
) -> Result<Vec<u8>, SimulateError> {
    if source == SubframeSource::Warp {
        return Ok(artifacts::warp_exposure(
            &world.camera.lens(),
            renderer.rays(),
            &clean.rgb,
            &clean.depth_mm,
            pose,
            subposes,
        ));
    }
    let centre = subposes.iter().position(|p| p == pose);
    let others: Vec<Pose> = subposes
        .iter()
        .enumerate()
        .filter(|&(k, _)| Some(k) != centre)
        .map(|(_, p)| *p)
        .collect();
    let flatten = |f: &Frame| -> Vec<u8> { f.rgb.iter().flatten().copied().collect() };
    let mut flat: Vec<Vec<u8>> = renderer
        .render(world, &others, RGB_ONLY)?
        .iter()
        .map(flatten)
        .collect();
    if let Some(k) = centre {
        flat.insert(k, flatten(clean));
    }
    let views: Vec<&[u8]> = flat.iter().map(Vec::as_slice).collect();
    Ok(artifacts::accumulate_subframes(
        &views,
        clean.width,
        clean.height,
    ))
}

/// Simulates frame `index` of the world's flight, exposed as `render` says (shutter, sub-frames
/// and how they are made).
pub fn simulate_frame(
    world: &PatientWorld,
    renderer: &Renderer,
    index: usize,
    render: &RenderSpec,
    thresholds: &DegradedThresholds,
) -> Result<SimFrame, SimulateError> {
    simulate_frame_with(world, renderer, index, render, thresholds, true)
}

/// [`simulate_frame`], optionally without rendering the exposure's sub-frames. Without them
/// the frame's RGB has no motion blur, but its blur length, masks, degraded flag, depth and
/// labels are the same: what a closed-loop run needs when its cue source never looks at the
/// pixels (ground-truth-perturbed cues), for a fraction of the rendering time.
pub fn simulate_frame_with(
    world: &PatientWorld,
    renderer: &Renderer,
    index: usize,
    render: &RenderSpec,
    thresholds: &DegradedThresholds,
    accumulate_rgb: bool,
) -> Result<SimFrame, SimulateError> {
    let t = world.flight.frame_time_s(index);
    let sample = world.flight.sample(t);
    let pose = sample.world_from_camera;
    let mut times = StageTimes::default();
    let clock = std::time::Instant::now();
    let clean = renderer
        .render(world, std::slice::from_ref(&pose), Channels::ALL)?
        .pop()
        .ok_or_else(|| SimulateError::Render("no frame rendered".to_owned()))?;
    times.render_ms = ms_since(clock);
    let clock = std::time::Instant::now();
    let subposes = world.subframe_poses(index, render.shutter_s, render.subframes);
    let (blurred, blur_px) = match (subposes.first(), subposes.last()) {
        (Some(open), Some(close)) => {
            let blur = artifacts::blur_length_px_from_rays(
                &world.camera.lens(),
                renderer.rays(),
                &clean.depth_mm,
                open,
                close,
            );
            let acc = if accumulate_rgb {
                Some(accumulate_exposure(
                    world,
                    renderer,
                    &clean,
                    &pose,
                    &subposes,
                    render.subframe_source,
                )?)
            } else {
                None
            };
            (acc, blur)
        }
        _ => (None, 0.0),
    };
    times.blur_ms = ms_since(clock);
    let clock = std::time::Instant::now();
    let active = world.schedule.active_at(t);
    let input = ArtifactInput {
        camera: &world.camera,
        frame_index: index as u64,
        t_s: t,
        seed: world.seed,
        clean: &clean,
        blurred_rgb: blurred.as_deref(),
        blur_px,
        wall_contact: sample.wall_contact,
    };
    let out = artifacts::apply(&input, &active);
    let degraded = artifacts::is_degraded(&out.mask, blur_px, thresholds);
    times.artifacts_ms = ms_since(clock);
    let clock = std::time::Instant::now();
    let labels = frame_labels(
        world.airway.tree(),
        &world.landmarks,
        &world.all_branches,
        &world.camera,
        &world.scene.bvh,
        &pose,
        Some(sample.branch),
    );
    times.labels_ms = ms_since(clock);
    Ok(SimFrame {
        index,
        sample,
        clean,
        rgb: out.rgb,
        mask: out.mask,
        kinds: out.kinds,
        blur_px,
        degraded,
        labels,
        times,
    })
}
