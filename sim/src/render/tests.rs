//! Renderer tests: exact depth on analytic prisms for both lens models, channel conventions,
//! the committed frame golden, thread-count determinism, and the fast path's agreement.

use glam::{Quat, Vec3};

use super::*;
use crate::camera::{Camera, CameraModel};
use crate::pose::Pose;
use crate::raycast::shapes::{closed_cylinder, closed_cylinder_exit, tube_network, y_bifurcation};

const R: f32 = 8.0;
const LEN: f32 = 80.0;
const SEG: u32 = 96;

fn cylinder_scene(texture: MucosaTexture) -> Scene {
    Scene::new(
        closed_cylinder(R, LEN, SEG, 40, 0),
        Appearance::default(),
        texture,
    )
    .expect("valid")
}

fn fisheye(size: u32) -> Camera {
    Camera {
        model: CameraModel::Fisheye,
        width: size,
        height: size,
        fx: 0.4 * f64::from(size),
        fy: 0.4 * f64::from(size),
        cx: 0.5 * f64::from(size) - 0.5,
        cy: 0.5 * f64::from(size) - 0.5,
        distortion: vec![0.05, -0.01, 0.002, -0.0005],
        fps: 15.0,
        near_mm: 0.1,
        far_mm: 250.0,
    }
}

/// A pose inside the cylinder, tilted off the axis so rays hit facets, the far cap and (for the
/// fisheye) the walls at wide angles.
fn inside_pose() -> Pose {
    let rotation = Quat::from_rotation_x(0.25) * Quat::from_rotation_z(0.4);
    Pose::new(rotation, Vec3::new(1.5, -2.0, 12.0))
}

#[test]
fn depth_is_exact_in_a_cylinder_for_both_models() {
    let scene = cylinder_scene(MucosaTexture::flat());
    let pose = inside_pose();
    for camera in [
        Camera::default_bronchoscope()
            .scaled(96, 96)
            .expect("valid"),
        fisheye(96),
    ] {
        let renderer = CpuRenderer::new(&camera).expect("valid");
        let frame = renderer.render(&scene, &pose, Channels::ALL);
        let mut worst = 0.0f64;
        let mut checked = 0;
        for (i, &dir) in renderer.rays().dirs_camera.iter().enumerate() {
            if dir.z <= 0.0 {
                assert_eq!(frame.depth_mm[i], 0.0);
                assert_eq!(frame.branch_ids[i], Frame::NO_BRANCH);
                assert_eq!(frame.rgb[i], [0, 0, 0]);
                continue;
            }
            let dir_world = pose.transform_vector(dir);
            let t =
                closed_cylinder_exit(R, LEN, SEG, pose.translation_mm, dir_world).expect("exits");
            let expected_z = t * f64::from(dir.z);
            if expected_z < camera.near_mm + 1e-3 {
                // Grazing rays of the wide fisheye reach the wall before the near plane.
                assert!(frame.depth_mm[i] == 0.0 || expected_z >= camera.near_mm - 1e-3);
                continue;
            }
            worst = worst.max((f64::from(frame.depth_mm[i]) - expected_z).abs());
            checked += 1;
            // Lumen-facing unit normals, facing the camera.
            let n = Vec3::from_array(frame.normals_camera[i]);
            assert!(
                (n.length() - 1.0).abs() < 1e-4,
                "pixel {i} dir {dir} n {n} depth {} expected {expected_z}",
                frame.depth_mm[i]
            );
            assert!(n.dot(dir) < 0.0);
            assert_eq!(frame.branch_ids[i], 0);
        }
        assert!(
            checked > 96 * 96 * 3 / 4,
            "{:?}: {checked} pixels",
            camera.model
        );
        assert!(
            worst < 1e-3,
            "{:?}: worst depth error {worst} mm",
            camera.model
        );
    }
}

/// The first hit of a ray over every triangle of `mesh`, in f64 (Möller–Trumbore): an
/// independent reference for the f32 watertight BVH path.
fn exact_first_hit(mesh: &crate::mesh::TriMesh, origin: Vec3, dir: Vec3) -> Option<f64> {
    let o = origin.as_dvec3();
    let d = dir.as_dvec3();
    let mut best: Option<f64> = None;
    for t in 0..mesh.triangle_count() {
        let [a, b, c] = mesh.triangle_positions(t).map(|p| p.as_dvec3());
        let e1 = b - a;
        let e2 = c - a;
        let p = d.cross(e2);
        let det = e1.dot(p);
        if det.abs() < 1e-18 {
            continue;
        }
        let inv = 1.0 / det;
        let s = o - a;
        let u = s.dot(p) * inv;
        let q = s.cross(e1);
        let v = d.dot(q) * inv;
        let t_hit = e2.dot(q) * inv;
        if u >= 0.0 && v >= 0.0 && u + v <= 1.0 && t_hit > 0.0 && best.is_none_or(|b| t_hit < b) {
            best = Some(t_hit);
        }
    }
    best
}

#[test]
fn depth_is_exact_at_a_y_bifurcation_for_both_models() {
    let mesh = y_bifurcation(8.0, 40.0, 32, 0.5);
    let scene =
        Scene::new(mesh.clone(), Appearance::default(), MucosaTexture::flat()).expect("valid");
    // In the parent, looking down at the junction: rays hit the parent wall, the open junction
    // and the daughters' walls.
    let pose = Pose::looking(
        Vec3::new(0.5, -0.5, -12.0),
        Vec3::new(0.05, 0.1, -1.0),
        Vec3::Y,
    )
    .expect("valid");
    for camera in [
        Camera::default_bronchoscope()
            .scaled(40, 40)
            .expect("valid"),
        fisheye(40),
    ] {
        let renderer = CpuRenderer::new(&camera).expect("valid");
        let frame = renderer.render(&scene, &pose, Channels::ALL);
        let mut ids = std::collections::BTreeSet::new();
        let mut worst = 0.0f64;
        for (i, &dir) in renderer.rays().dirs_camera.iter().enumerate() {
            if dir.z <= 0.0 {
                continue;
            }
            let dir_world = pose.transform_vector(dir);
            let expected = exact_first_hit(&mesh, pose.translation_mm, dir_world)
                .map(|t| t * f64::from(dir.z))
                .filter(|&z| z >= camera.near_mm && z <= camera.far_mm)
                .unwrap_or(0.0);
            worst = worst.max((f64::from(frame.depth_mm[i]) - expected).abs());
            ids.insert(frame.branch_ids[i]);
        }
        assert!(
            worst < 1e-3,
            "{:?}: worst depth error {worst} mm",
            camera.model
        );
        assert!(
            ids.contains(&0) && ids.contains(&1) && ids.contains(&2),
            "{ids:?}"
        );
    }
}

#[test]
fn looking_down_the_lumen_is_bright_near_and_dark_far() {
    let texture = MucosaTexture::bake(5, &TextureParams::default()).expect("bakes");
    let scene = cylinder_scene(texture);
    let camera = Camera::default_bronchoscope()
        .scaled(64, 64)
        .expect("valid");
    let renderer = CpuRenderer::new(&camera).expect("valid");
    let pose = Pose::looking(Vec3::new(0.0, 0.0, 4.0), Vec3::Z, Vec3::Y).expect("valid");
    let frame = renderer.render(&scene, &pose, Channels::ALL);
    let luma = |i: usize| {
        let [r, g, b] = frame.rgb[i];
        0.3 * f32::from(r) + 0.6 * f32::from(g) + 0.1 * f32::from(b)
    };
    let mean_luma = |keep: &dyn Fn(f32) -> bool| {
        let picked: Vec<f32> = (0..frame.depth_mm.len())
            .filter(|&i| keep(frame.depth_mm[i]))
            .map(luma)
            .collect();
        assert!(!picked.is_empty());
        picked.iter().sum::<f32>() / picked.len() as f32
    };
    // Near wall (< 12 mm) against the distal lumen and far cap (> 40 mm).
    let near = mean_luma(&|d| d > 0.0 && d < 12.0);
    let far = mean_luma(&|d| d > 40.0);
    assert!(
        near > 100.0 && far < 45.0 && near > 3.0 * far,
        "near {near}, far {far}"
    );
    assert!(
        frame.depth_mm[32 * 64 + 32] > 70.0,
        "the centre sees the far cap"
    );
    // Pink: red above green and blue on the wall.
    let [r, g, b] = frame.rgb[32 * 64 + 1];
    assert!(r > g && r > b, "{:?}", [r, g, b]);
}

/// Golden frame hash of the CPU renderer: a fixed cylinder scene (seeded texture, rings on) and
/// pose at 64×64, hashed by [`Frame::fnv1a`] (depth f32 bits, then RGB bytes).
///
/// The contract: same inputs give byte-identical frames on every run and thread count. It fails
/// when anything in the camera, BVH, traversal, shading or texture changes the output. If such a
/// change is intended, look at the frame (`BRONCHOSIM_PREVIEW_DIR=out cargo test -p bronchosim
/// --lib render::tests::preview -- --ignored` writes PNGs), then regenerate with
/// `cargo test -p bronchosim --lib render::tests::golden_frame_hash` and copy the `got` value
/// from the failure message into `GOLDEN`.
#[test]
fn golden_frame_hash() {
    const GOLDEN: (usize, u64) = (4096, 7_262_844_534_370_267_225);
    let frame = golden_frame();
    assert_eq!(
        (frame.depth_mm.len(), frame.fnv1a()),
        GOLDEN,
        "got (len, hash)"
    );
}

fn golden_frame() -> Frame {
    cylinder_frame(64)
}

/// The golden scene and pose at `side`×`side`.
fn cylinder_frame(side: u32) -> Frame {
    let params = TextureParams {
        along_texels: 128,
        around_texels: 64,
        ..TextureParams::default()
    };
    let mut scene = cylinder_scene(MucosaTexture::bake(11, &params).expect("bakes"));
    scene.cartilage_by_branch = vec![1.0];
    let camera = Camera::default_bronchoscope()
        .scaled(side, side)
        .expect("valid");
    let renderer = CpuRenderer::new(&camera).expect("valid");
    renderer.render(&scene, &inside_pose(), Channels::ALL)
}

#[test]
fn identical_at_one_and_two_threads() {
    let pool = |n| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .expect("pool")
    };
    // 64×64 casts packets, 160×160 rasterises its primary visibility.
    for side in [64, 160] {
        let one = pool(1).install(|| cylinder_frame(side));
        let two = pool(2).install(|| cylinder_frame(side));
        assert_eq!(one, two);
        assert_eq!(one.fnv1a(), two.fnv1a());
    }
}

#[test]
fn fast_path_matches_the_full_renderer() {
    let scene = Scene::new(
        tube_network(9.0, 60.0, 4, 48, 1.0),
        Appearance::default(),
        MucosaTexture::flat(),
    )
    .expect("valid");
    let camera = Camera::default_bronchoscope()
        .scaled(32, 32)
        .expect("valid");
    let full = CpuRenderer::new(&camera).expect("valid");
    let fast = DepthRenderer::new(&camera).expect("valid");
    let pose = Pose::looking(
        Vec3::new(0.5, 0.0, -20.0),
        Vec3::new(0.1, 0.05, -1.0),
        Vec3::Y,
    )
    .expect("valid");
    let frame = full.render(&scene, &pose, Channels::ALL);
    let mut depth = vec![-1.0; 32 * 32];
    let mut ids = vec![7u16; 32 * 32];
    fast.render(&scene, &pose, &mut depth, Some(&mut ids))
        .expect("sizes match");
    assert_eq!(depth, frame.depth_mm);
    assert_eq!(ids, frame.branch_ids);
    // Several branches are in view down the network.
    let mut seen: Vec<u16> = ids
        .iter()
        .copied()
        .filter(|&b| b != Frame::NO_BRANCH)
        .collect();
    seen.sort_unstable();
    seen.dedup();
    assert!(seen.len() >= 3, "{seen:?}");
    // Depth-only agrees too, and so does a depth-only full render.
    let mut depth_only = vec![0.0; 32 * 32];
    fast.render(&scene, &pose, &mut depth_only, None)
        .expect("sizes match");
    assert_eq!(depth_only, depth);
    assert_eq!(full.render(&scene, &pose, Channels::DEPTH).depth_mm, depth);
    // A wider grid (the full renderer rasterises it; the fast path walks it in lists) agrees too.
    let wide_camera = Camera::default_bronchoscope()
        .scaled(128, 128)
        .expect("valid");
    let wide = DepthRenderer::new(&wide_camera).expect("valid");
    let mut wide_depth = vec![0.0; 128 * 128];
    let mut wide_ids = vec![0u16; 128 * 128];
    wide.render(&scene, &pose, &mut wide_depth, Some(&mut wide_ids))
        .expect("sizes match");
    let wide_frame =
        CpuRenderer::new(&wide_camera)
            .expect("valid")
            .render(&scene, &pose, Channels::ALL);
    assert_eq!(wide_depth, wide_frame.depth_mm);
    assert_eq!(wide_ids, wide_frame.branch_ids);
    // Wrong buffer sizes are errors, not panics.
    let mut short = vec![0.0; 10];
    let err = fast
        .render(&scene, &pose, &mut short, None)
        .expect_err("too short");
    assert!(err.to_string().contains("depth_mm"), "{err}");
}

#[test]
fn far_plane_clips() {
    let scene = cylinder_scene(MucosaTexture::flat());
    let camera = Camera {
        far_mm: 30.0,
        ..Camera::default_bronchoscope()
            .scaled(16, 16)
            .expect("valid")
    };
    let renderer = CpuRenderer::new(&camera).expect("valid");
    let pose = Pose::looking(Vec3::new(0.0, 0.0, 4.0), Vec3::Z, Vec3::Y).expect("valid");
    let frame = renderer.render(&scene, &pose, Channels::ALL);
    // The far cap (76 mm) is past the far plane; the walls near the rim are not.
    let centre = 8 * 16 + 8;
    assert_eq!(frame.depth_mm[centre], 0.0);
    assert_eq!(frame.branch_ids[centre], Frame::NO_BRANCH);
    assert!(frame.depth_mm.iter().all(|&d| d <= 30.0));
    assert!(frame.depth_mm.iter().any(|&d| d > 0.0));
}

#[test]
fn bad_scenes_are_rejected() {
    let mut mesh = closed_cylinder(R, LEN, 8, 2, 0);
    mesh.normals.pop();
    let err = Scene::new(mesh, Appearance::default(), MucosaTexture::flat()).expect_err("short");
    assert!(err.to_string().contains("normals"), "{err}");
    let mut mesh = closed_cylinder(R, LEN, 8, 2, 0);
    mesh.branch_ids[3] = 70_000;
    let err = Scene::new(mesh, Appearance::default(), MucosaTexture::flat()).expect_err("id");
    assert!(err.to_string().contains("70000"), "{err}");
}

/// Writes preview PNGs of a tube network and a cylinder to `$BRONCHOSIM_PREVIEW_DIR` (to look
/// at the shading by eye).
#[test]
#[ignore = "writes files for a person to look at"]
fn preview() {
    let Some(dir) = std::env::var_os("BRONCHOSIM_PREVIEW_DIR") else {
        return;
    };
    let dir = std::path::PathBuf::from(dir);
    std::fs::create_dir_all(&dir).expect("preview folder");
    let texture = MucosaTexture::bake(7, &TextureParams::default()).expect("bakes");
    let mut scene = Scene::new(
        tube_network(9.0, 100.0, 5, 96, 2.0),
        Appearance::default(),
        texture,
    )
    .expect("valid");
    scene.cartilage_by_branch = vec![1.0, 0.8, 0.8, 0.35, 0.35, 0.35, 0.35];
    let camera = Camera::default_bronchoscope();
    let renderer = CpuRenderer::new(&camera).expect("valid");
    let poses = [
        (
            "network_trachea",
            Pose::looking(
                Vec3::new(1.0, 0.5, -40.0),
                Vec3::new(0.05, 0.0, -1.0),
                Vec3::Y,
            ),
        ),
        (
            "network_wall",
            Pose::looking(
                Vec3::new(-3.0, 0.0, -50.0),
                Vec3::new(0.5, 0.1, -1.0),
                Vec3::Y,
            ),
        ),
        (
            "network_carina",
            Pose::looking(
                Vec3::new(0.0, 0.0, -80.0),
                Vec3::new(0.0, 0.0, -1.0),
                Vec3::Y,
            ),
        ),
    ];
    for (name, pose) in poses {
        let frame = renderer.render(&scene, &pose.expect("valid"), Channels::ALL);
        frame
            .rgb_image()
            .expect("rgb rendered")
            .save(dir.join(format!("{name}.png")))
            .expect("writes");
    }
}
