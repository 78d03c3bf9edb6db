//! Ground-truth-perturbed cue benchmarks (issue 5, items 1–2): what one frame of simulated
//! network output costs in the closed loop.
//!
//! - `perturbed_256_to_378`: default `[cues]` on a 256×256 frame (depth resampled to 378×378,
//!   warped, blurred, noisy, with holes; landmarks with misses, false alarms and swaps);
//! - `perturbed_landmarks_only_256`: the same with depth off;
//! - `absrel_after_fit_256`: the cue-quality figure of one frame.
//!
//! The truth is the depth of a closed cylinder (radius 8 mm, 120 mm long) seen from 10 mm in,
//! looking down it with a small tilt, by the default bronchoscope; twelve landmarks, four of
//! them visible. Run: `cargo bench -p bronchosim-tracker --bench cues`.

use std::hint::black_box;

use bronchosim::camera::Camera;
use bronchosim::labels::{FrameLabels, LandmarkLabel};
use bronchosim::pose::Pose;
use bronchosim::raycast::shapes::closed_cylinder;
use bronchosim::render::{Appearance, DepthRenderer, MucosaTexture, Scene};
use bronchosim_tracker::cues::{
    CueInput, CueSource, CueTruth, PerturbedCueParams, PerturbedCues, absrel_after_fit,
};
use criterion::{Criterion, criterion_group, criterion_main};
use glam::Vec3;

fn truth_frame() -> (Camera, Vec<f32>, FrameLabels) {
    let camera = Camera::default_bronchoscope();
    let scene = Scene::new(
        closed_cylinder(8.0, 120.0, 128, 60, 0),
        Appearance::default(),
        MucosaTexture::flat(),
    )
    .expect("valid scene");
    let renderer = DepthRenderer::new(&camera).expect("valid camera");
    let pose = Pose::looking(
        Vec3::new(0.0, 0.0, 10.0),
        Vec3::new(0.05, 0.03, 1.0),
        Vec3::Y,
    )
    .expect("valid pose");
    let mut depth_mm = vec![0.0; renderer.pixel_count()];
    renderer
        .render(&scene, &pose, &mut depth_mm, None)
        .expect("sized buffer");
    let landmarks = (0..12)
        .map(|i| LandmarkLabel {
            branch: format!("B{i}"),
            visible: i < 4,
            u: 100.0 + 15.0 * i as f32,
            v: 120.0,
        })
        .collect();
    let labels = FrameLabels {
        branch: None,
        landmarks,
        visible_branches: Vec::new(),
    };
    (camera, depth_mm, labels)
}

fn bench_cues(c: &mut Criterion) {
    let (camera, depth_mm, labels) = truth_frame();
    let truth = CueTruth {
        depth_mm: &depth_mm,
        labels: &labels,
        artifact_mask: &[],
        blur_px: 0.0,
        degraded: false,
    };
    let siblings = vec![
        ("B0".to_owned(), "B1".to_owned()),
        ("B2".to_owned(), "B3".to_owned()),
    ];
    let mut run = |name: &str, params: &PerturbedCueParams| {
        let mut source = PerturbedCues::new(params, camera.width, camera.height, 1)
            .expect("valid params")
            .with_siblings(siblings.clone());
        let mut index = 0usize;
        c.bench_function(name, |b| {
            b.iter(|| {
                index += 1;
                let input = CueInput {
                    index,
                    t_s: index as f64 / 15.0,
                    clip: &[],
                    truth: Some(truth),
                };
                black_box(source.cues(&input).expect("cues"))
            })
        });
    };
    run("perturbed_256_to_378", &PerturbedCueParams::default());
    let mut landmarks_only = PerturbedCueParams::default();
    landmarks_only.depth.enabled = false;
    run("perturbed_landmarks_only_256", &landmarks_only);

    let mut source = PerturbedCues::new(
        &PerturbedCueParams::default(),
        camera.width,
        camera.height,
        1,
    )
    .expect("valid params");
    let input = CueInput {
        index: 0,
        t_s: 0.0,
        clip: &[],
        truth: Some(truth),
    };
    let cue = source
        .cues(&input)
        .expect("cues")
        .depth
        .expect("a depth cue");
    c.bench_function("absrel_after_fit_256", |b| {
        b.iter(|| {
            black_box(absrel_after_fit(
                &cue,
                &depth_mm,
                camera.width,
                camera.height,
            ))
        })
    });
}

criterion_group!(benches, bench_cues);
criterion_main!(benches);
