//! CPU/GPU parity and GPU renderer behaviour.
//!
//! Contract (issue 3, item 5): on the same frames, depth within 0.5 % on at least 99 % of
//! pixels, branch ids equal on at least 99 %, RGB mean absolute difference at most 3/255.
//! These tests skip with a printed reason where no adapter exists, unless
//! `BRONCHOSIM_REQUIRE_GPU=1` (CI), which makes a missing adapter a failure.

use std::sync::OnceLock;

use glam::Vec3;

use super::{GpuContext, GpuError, GpuRenderer, GpuScene};
use crate::camera::{Camera, CameraModel};
use crate::pose::Pose;
use crate::raycast::shapes::{closed_cylinder, closed_cylinder_exit, tube_network};
use crate::render::{
    Appearance, Channels, CpuRenderer, Frame, MucosaTexture, Scene, TextureParams,
};

/// The shared device, or `None` (after printing why) when the test should skip.
fn context() -> Option<&'static GpuContext> {
    static CONTEXT: OnceLock<Result<GpuContext, String>> = OnceLock::new();
    let opened = CONTEXT.get_or_init(|| GpuContext::new().map_err(|e| e.to_string()));
    match opened {
        Ok(context) => Some(context),
        Err(reason) => {
            let required = std::env::var("BRONCHOSIM_REQUIRE_GPU").is_ok_and(|v| v == "1");
            assert!(
                !required,
                "BRONCHOSIM_REQUIRE_GPU=1 but no GPU adapter: {reason}"
            );
            eprintln!("skipping GPU test: {reason}");
            None
        }
    }
}

fn fisheye(width: u32, height: u32) -> Camera {
    Camera {
        model: CameraModel::Fisheye,
        width,
        height,
        fx: 0.36 * f64::from(width),
        fy: 0.37 * f64::from(width),
        cx: 0.5 * f64::from(width) - 0.5,
        cy: 0.5 * f64::from(height) - 0.25,
        distortion: vec![-0.02, 0.003, -0.001, 0.0002],
        fps: 30.0,
        near_mm: 0.1,
        far_mm: 200.0,
    }
}

fn bronchoscope(width: u32, height: u32) -> Camera {
    Camera::default_bronchoscope()
        .scaled(width, height)
        .expect("scales")
}

fn textured(mesh: crate::mesh::TriMesh, cartilage: Vec<f32>) -> Scene {
    let params = TextureParams {
        along_texels: 128,
        around_texels: 64,
        ..TextureParams::default()
    };
    let texture = MucosaTexture::bake(11, &params).expect("bakes");
    let mut scene = Scene::new(mesh, Appearance::default(), texture).expect("valid scene");
    scene.cartilage_by_branch = cartilage;
    scene
}

fn cylinder_scene() -> Scene {
    textured(closed_cylinder(8.0, 80.0, 64, 40, 0), vec![1.0])
}

fn network_scene() -> Scene {
    textured(
        tube_network(8.0, 40.0, 4, 32, 1.0),
        vec![1.0, 0.8, 0.8, 0.35],
    )
}

/// Poses inside the cylinder: down the lumen, at the near wall, tilted, and back at a cap.
fn cylinder_poses() -> Vec<Pose> {
    let look = |eye: Vec3, forward: Vec3| Pose::looking(eye, forward, Vec3::Y).expect("valid");
    vec![
        look(Vec3::new(0.0, 0.0, 5.0), Vec3::Z),
        look(Vec3::new(1.5, -0.5, 10.0), Vec3::new(0.2, -0.1, 1.0)),
        look(Vec3::new(-4.0, 2.0, 30.0), Vec3::new(-1.0, 0.3, 0.4)),
        look(Vec3::new(2.0, 3.0, 60.0), Vec3::new(0.1, 0.2, -1.0)),
        Pose::looking(
            Vec3::new(0.0, -5.0, 40.0),
            Vec3::new(0.0, 1.0, 0.2),
            Vec3::X,
        )
        .expect("valid"),
    ]
}

/// Poses down the network's trachea towards the first bifurcations (its axis is −z).
fn network_poses() -> Vec<Pose> {
    let look = |eye: Vec3, forward: Vec3| Pose::looking(eye, forward, Vec3::Y).expect("valid");
    vec![
        look(Vec3::new(0.0, 0.0, -5.0), -Vec3::Z),
        look(Vec3::new(1.0, 1.0, -20.0), Vec3::new(0.15, 0.05, -1.0)),
        look(Vec3::new(-2.0, 0.5, -32.0), Vec3::new(-0.3, 0.0, -1.0)),
    ]
}

/// How two frames differ, in the terms of the parity contract.
#[derive(Debug)]
struct Parity {
    /// Share of pixels whose depths agree within 0.5 % (both 0 counts as agreement).
    depth_within: f64,
    /// Share of pixels with equal branch ids.
    ids_equal: f64,
    /// Mean absolute difference over all RGB bytes, in 1/255 steps.
    rgb_mad: f64,
    /// Share of pixels hit in both whose normals agree within 0.5°.
    normals_within: f64,
}

fn parity(cpu: &Frame, gpu: &Frame) -> Parity {
    assert_eq!((cpu.width, cpu.height), (gpu.width, gpu.height));
    let n = cpu.depth_mm.len();
    assert_eq!(gpu.depth_mm.len(), n);
    let depth_ok = cpu
        .depth_mm
        .iter()
        .zip(&gpu.depth_mm)
        .filter(|&(&a, &b)| (a == 0.0 && b == 0.0) || (a - b).abs() <= 0.005 * a.abs().max(b.abs()))
        .count();
    let ids_ok = cpu
        .branch_ids
        .iter()
        .zip(&gpu.branch_ids)
        .filter(|(a, b)| a == b)
        .count();
    let rgb_sum: u64 = cpu
        .rgb
        .iter()
        .flatten()
        .zip(gpu.rgb.iter().flatten())
        .map(|(&a, &b)| u64::from(a.abs_diff(b)))
        .sum();
    let cos_tol = 0.5f32.to_radians().cos();
    let (mut both_hit, mut normals_ok) = (0usize, 0usize);
    for ((a, b), (da, db)) in cpu
        .normals_camera
        .iter()
        .zip(&gpu.normals_camera)
        .zip(cpu.depth_mm.iter().zip(&gpu.depth_mm))
    {
        if *da > 0.0 && *db > 0.0 {
            both_hit += 1;
            if Vec3::from_array(*a).dot(Vec3::from_array(*b)) >= cos_tol {
                normals_ok += 1;
            }
        }
    }
    Parity {
        depth_within: depth_ok as f64 / n as f64,
        ids_equal: ids_ok as f64 / n as f64,
        rgb_mad: rgb_sum as f64 / (3 * n) as f64,
        normals_within: normals_ok as f64 / both_hit.max(1) as f64,
    }
}

/// Renders `poses` on both renderers, checks the parity contract, and returns the CPU frames
/// (empty when the test skips) so callers can check the frames are not trivially equal.
fn assert_parity(scene: &Scene, camera: &Camera, poses: &[Pose]) -> Vec<Frame> {
    let Some(context) = context() else {
        return Vec::new();
    };
    let gpu_scene = GpuScene::new(context, scene).expect("uploads");
    let mut gpu = GpuRenderer::new(context, &gpu_scene, camera).expect("gpu renderer");
    let cpu = CpuRenderer::new(camera).expect("cpu renderer");
    let gpu_frames = gpu.render_batch(poses, Channels::ALL).expect("renders");
    assert_eq!(gpu_frames.len(), poses.len());
    let mut cpu_frames = Vec::with_capacity(poses.len());
    for (i, (pose, g)) in poses.iter().zip(&gpu_frames).enumerate() {
        let c = cpu.render(scene, pose, Channels::ALL);
        // Non-trivial frames: mostly wall, and lit (two black frames would agree on RGB).
        let hits = c.depth_mm.iter().filter(|&&d| d > 0.0).count();
        assert!(
            hits > c.depth_mm.len() / 2,
            "pose {i} sees too little wall ({hits} hits)"
        );
        let mean_rgb =
            c.rgb.iter().flatten().map(|&b| f64::from(b)).sum::<f64>() / (3 * c.rgb.len()) as f64;
        assert!(
            mean_rgb > 10.0,
            "pose {i} is nearly black (mean {mean_rgb})"
        );
        let p = parity(&c, g);
        eprintln!(
            "{} {}x{} pose {i}: {p:?}",
            context.describe(),
            camera.width,
            camera.height
        );
        assert!(p.depth_within >= 0.99, "pose {i}: {p:?}");
        assert!(p.ids_equal >= 0.99, "pose {i}: {p:?}");
        assert!(p.rgb_mad <= 3.0, "pose {i}: {p:?}");
        // Tighter than the contract on purpose: the WGSL port computes the CPU's f32 shading
        // in the same order, so only rounding-boundary bytes differ (measured on lavapipe:
        // < 1e-4 steps). A porting slip such as cos²θ for cos⁴θ in the vignetting measures
        // 3.1 steps and would pass the contract's 3/255; 0.5 steps catches it.
        assert!(p.rgb_mad <= 0.5, "pose {i}: {p:?}");
        assert!(p.normals_within >= 0.99, "pose {i}: {p:?}");
        cpu_frames.push(c);
    }
    cpu_frames
}

#[test]
fn parity_in_a_cylinder_with_the_bronchoscope_lens() {
    assert_parity(&cylinder_scene(), &bronchoscope(96, 96), &cylinder_poses());
}

#[test]
fn parity_in_a_cylinder_with_a_fisheye_lens() {
    assert_parity(&cylinder_scene(), &fisheye(80, 64), &cylinder_poses());
}

#[test]
fn parity_in_a_branching_network() {
    let frames = assert_parity(&network_scene(), &bronchoscope(96, 96), &network_poses());
    // The views down to the bifurcation see several branches, so id parity means something.
    for frame in frames.iter().skip(1) {
        let mut ids: Vec<u16> = frame.branch_ids.clone();
        ids.sort_unstable();
        ids.dedup();
        ids.retain(|&id| id != Frame::NO_BRANCH);
        assert!(ids.len() >= 2, "only branches {ids:?} in view");
    }
}

#[test]
fn depth_is_the_analytic_cylinder_depth() {
    let Some(context) = context() else { return };
    let (radius_mm, length_mm, segments) = (8.0, 80.0, 64);
    let scene = textured(
        closed_cylinder(radius_mm, length_mm, segments, 40, 0),
        vec![],
    );
    let gpu_scene = GpuScene::new(context, &scene).expect("uploads");
    for camera in [bronchoscope(48, 48), fisheye(40, 32)] {
        let mut gpu = GpuRenderer::new(context, &gpu_scene, &camera).expect("gpu renderer");
        let rays = crate::camera::RayTable::new(&camera);
        for pose in cylinder_poses() {
            let frame = gpu.render(&pose, Channels::DEPTH).expect("renders");
            let mut checked = 0;
            for (dir, &depth) in rays.dirs_camera.iter().zip(&frame.depth_mm) {
                if dir.z <= 0.0 {
                    assert_eq!(depth, 0.0);
                    continue;
                }
                let world = pose.transform_vector(*dir);
                let t = closed_cylinder_exit(
                    radius_mm,
                    length_mm,
                    segments,
                    pose.translation_mm,
                    world,
                )
                .expect("inside a closed cylinder every ray exits");
                let expected = (t * f64::from(dir.z)) as f32;
                if expected < camera.near_mm as f32 || expected > camera.far_mm as f32 {
                    continue;
                }
                assert!(
                    (depth - expected).abs() <= 1e-3,
                    "depth {depth} vs analytic {expected} for ray {dir}"
                );
                checked += 1;
            }
            assert!(checked > 500, "only {checked} pixels checked");
        }
    }
}

#[test]
fn batches_equal_single_frames_and_buffers_are_reused() {
    let Some(context) = context() else { return };
    let scene = cylinder_scene();
    let gpu_scene = GpuScene::new(context, &scene).expect("uploads");
    let camera = bronchoscope(40, 40);
    // A batch of 2 forces three submits for five poses through the same buffers.
    let mut gpu = GpuRenderer::with_batch(context, &gpu_scene, &camera, 2).expect("renderer");
    assert_eq!(gpu.max_batch(), 2);
    let poses = cylinder_poses();
    let batch = gpu.render_batch(&poses, Channels::ALL).expect("renders");
    for (pose, framed) in poses.iter().zip(&batch) {
        let single = gpu.render(pose, Channels::ALL).expect("renders");
        assert_eq!(&single, framed);
    }
    // Different poses give different frames (the pose upload is not stale).
    assert_ne!(batch[0].depth_mm, batch[1].depth_mm);
}

#[test]
fn disabled_channels_are_empty_and_depth_is_unchanged() {
    let Some(context) = context() else { return };
    let scene = cylinder_scene();
    let gpu_scene = GpuScene::new(context, &scene).expect("uploads");
    let mut gpu = GpuRenderer::new(context, &gpu_scene, &bronchoscope(32, 32)).expect("renderer");
    let pose = cylinder_poses()[1];
    let all = gpu.render(&pose, Channels::ALL).expect("renders");
    let depth = gpu.render(&pose, Channels::DEPTH).expect("renders");
    assert_eq!(depth.depth_mm, all.depth_mm);
    assert!(depth.rgb.is_empty() && depth.normals_camera.is_empty() && depth.branch_ids.is_empty());
    assert_eq!(all.rgb.len(), 32 * 32);
    assert_eq!(all.normals_camera.len(), 32 * 32);
    assert_eq!(all.branch_ids.len(), 32 * 32);
    // Missed pixels (the lens's black corners) follow the CPU's no-hit values.
    let corner = 0;
    assert_eq!(all.depth_mm[corner], 0.0);
    assert_eq!(all.branch_ids[corner], Frame::NO_BRANCH);
    assert_eq!(all.rgb[corner], [0; 3]);
    assert_eq!(all.normals_camera[corner], [0.0; 3]);
}

#[test]
fn appearance_changes_colour_only() {
    let Some(context) = context() else { return };
    let scene = cylinder_scene();
    let gpu_scene = GpuScene::new(context, &scene).expect("uploads");
    let mut gpu = GpuRenderer::new(context, &gpu_scene, &bronchoscope(32, 32)).expect("renderer");
    let pose = cylinder_poses()[0];
    let before = gpu.render(&pose, Channels::ALL).expect("renders");
    let dim = Appearance {
        light_power: 40.0,
        ..Appearance::default()
    };
    gpu.set_appearance(&dim).expect("valid");
    let after = gpu.render(&pose, Channels::ALL).expect("renders");
    assert_eq!(before.depth_mm, after.depth_mm);
    let sum = |f: &Frame| f.rgb.iter().flatten().map(|&b| u64::from(b)).sum::<u64>();
    assert!(sum(&after) < sum(&before));
    let bad = Appearance {
        exposure: -1.0,
        ..Appearance::default()
    };
    assert!(matches!(
        gpu.set_appearance(&bad),
        Err(GpuError::InvalidScene(_))
    ));
}

#[test]
fn an_invalid_camera_is_an_error_not_a_panic() {
    let Some(context) = context() else { return };
    let scene = cylinder_scene();
    let gpu_scene = GpuScene::new(context, &scene).expect("uploads");
    let mut camera = bronchoscope(32, 32);
    camera.fx = -1.0;
    let err = GpuRenderer::new(context, &gpu_scene, &camera).expect_err("rejected");
    assert!(matches!(err, GpuError::Camera(_)), "{err}");
}

/// A grown airway: the central tree of seed 7 (airways down to 4 mm), meshed at 0.75 mm.
fn airway_scene() -> (crate::anatomy::AirwayTree, Scene) {
    use crate::anatomy::{TreeParams, grow};
    use crate::mesh::{self, MeshParams};
    let params = TreeParams {
        min_diameter_mm: 4.0,
        max_generation: 8,
        ..TreeParams::adult()
    };
    let tree = grow(&params, 7).expect("grows");
    let mesh_params = MeshParams {
        voxel_mm: 0.75,
        ..MeshParams::default()
    };
    let mesh = mesh::build(&tree, &mesh_params).expect("meshes");
    let texture = MucosaTexture::bake(7, &TextureParams::default()).expect("bakes");
    let scene = Scene::new(mesh, Appearance::default(), texture)
        .expect("valid scene")
        .with_cartilage_from_tree(&tree);
    (tree, scene)
}

/// Poses on the centerlines of the trachea and main bronchi, looking down them.
fn airway_poses(tree: &crate::anatomy::AirwayTree) -> Vec<Pose> {
    let mut poses = Vec::new();
    for (name, share) in [
        ("Trachea", 0.5),
        ("Trachea", 0.8),
        ("RMB", 0.3),
        ("LMB", 0.5),
    ] {
        let branch = tree.branch_by_name(name).expect("named branch");
        let k = ((branch.points_mm.len() - 2) as f32 * share) as usize;
        let eye = branch.points_mm[k];
        let forward = branch.points_mm[k + 1] - eye;
        // Image "down" towards posterior (LPS +y), as a bronchoscopist holds the scope.
        poses.push(Pose::looking(eye, forward, Vec3::Y).expect("valid pose"));
    }
    poses
}

#[test]
fn parity_in_a_grown_airway() {
    if context().is_none() {
        return;
    }
    let (tree, scene) = airway_scene();
    let frames = assert_parity(&scene, &bronchoscope(128, 128), &airway_poses(&tree));
    // Looking down the trachea shows the carina and both main bronchi.
    let mut ids: Vec<u16> = frames.iter().flat_map(|f| f.branch_ids.clone()).collect();
    ids.sort_unstable();
    ids.dedup();
    assert!(ids.len() >= 3, "branches in view: {ids:?}");
}

#[test]
fn exact_ties_go_to_the_lowest_triangle_like_the_cpu() {
    let Some(context) = context() else { return };
    // Two coincident quads at z = 10 mm with different branch ids: every ray hits both at the
    // same t, and both renderers must report the quad that comes first in the mesh.
    let quads = |first_id: u32, second_id: u32| {
        let corners = [
            Vec3::new(-50.0, -50.0, 10.0),
            Vec3::new(50.0, -50.0, 10.0),
            Vec3::new(50.0, 50.0, 10.0),
            Vec3::new(-50.0, 50.0, 10.0),
        ];
        let mut mesh = crate::mesh::TriMesh::default();
        for id in [first_id, second_id] {
            let base = mesh.positions_mm.len() as u32;
            mesh.positions_mm.extend(corners);
            mesh.normals.extend([Vec3::Z; 4]);
            mesh.branch_ids.extend([id; 4]);
            mesh.surface_coords
                .extend([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]);
            mesh.triangles.push([base, base + 1, base + 2]);
            mesh.triangles.push([base, base + 2, base + 3]);
        }
        Scene::new(mesh, Appearance::default(), MucosaTexture::flat()).expect("valid scene")
    };
    let camera = bronchoscope(32, 32);
    let cpu = CpuRenderer::new(&camera).expect("cpu renderer");
    let pose = Pose::looking(Vec3::ZERO, Vec3::Z, Vec3::Y).expect("valid");
    for (first, second) in [(7, 3), (3, 7)] {
        let scene = quads(first, second);
        let gpu_scene = GpuScene::new(context, &scene).expect("uploads");
        let mut gpu = GpuRenderer::new(context, &gpu_scene, &camera).expect("renderer");
        let g = gpu.render(&pose, Channels::ALL).expect("renders");
        let c = cpu.render(&scene, &pose, Channels::ALL);
        let hit_ids: Vec<u16> = g
            .branch_ids
            .iter()
            .copied()
            .filter(|&id| id != Frame::NO_BRANCH)
            .collect();
        assert!(hit_ids.len() > 500, "{} pixels hit", hit_ids.len());
        assert!(
            hit_ids.iter().all(|&id| u32::from(id) == first),
            "GPU ids {hit_ids:?}"
        );
        assert_eq!(g.branch_ids, c.branch_ids);
        // Depth agrees to rounding (the GPU may contract a·b + c into an fma).
        for (a, b) in g.depth_mm.iter().zip(&c.depth_mm) {
            assert!((a - b).abs() <= 1e-5 * b.abs(), "depth {a} vs {b}");
        }
    }
}
