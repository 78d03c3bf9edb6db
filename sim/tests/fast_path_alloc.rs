//! The tracker's fast path allocates nothing per call (issue 3, item 3): a counting global
//! allocator watches repeated 32×32 calls, with and without branch ids, once the thread's ray
//! batch has grown on its first calls. Its own test binary, so no other test allocates meanwhile.

use std::alloc::System;

use bronchosim::camera::Camera;
use bronchosim::pose::Pose;
use bronchosim::raycast::shapes::tube_network;
use bronchosim::render::{Appearance, DepthRenderer, MucosaTexture, Scene};
use glam::Vec3;
use stats_alloc::{INSTRUMENTED_SYSTEM, Region, StatsAlloc};

#[global_allocator]
static GLOBAL: &StatsAlloc<System> = &INSTRUMENTED_SYSTEM;

#[test]
fn the_fast_path_allocates_nothing_per_call() {
    let scene = Scene::new(
        tube_network(9.0, 60.0, 4, 48, 1.0),
        Appearance::default(),
        MucosaTexture::flat(),
    )
    .expect("valid scene");
    let camera = Camera::default_bronchoscope()
        .scaled(32, 32)
        .expect("valid camera");
    let fast = DepthRenderer::new(&camera).expect("valid camera");
    // Down the network's trunk and into its branches, so the walk's lists differ per pose.
    let poses: Vec<Pose> = (0..6)
        .map(|i| {
            let f = i as f32;
            Pose::looking(
                Vec3::new(0.4 * f.sin(), 0.3 * f.cos(), -10.0 - 6.0 * f),
                Vec3::new(0.1 * f.cos(), 0.08 * f.sin(), -1.0),
                Vec3::Y,
            )
            .expect("valid pose")
        })
        .collect();
    let mut depth = vec![0.0f32; fast.pixel_count()];
    let mut ids = vec![0u16; fast.pixel_count()];
    let render_all = |depth: &mut [f32], ids: &mut [u16]| {
        for pose in &poses {
            fast.render(&scene, pose, depth, Some(&mut *ids))
                .expect("sizes match");
            fast.render(&scene, pose, depth, None).expect("sizes match");
        }
    };
    // The first calls grow this thread's batch to the largest of these frames.
    render_all(&mut depth, &mut ids);
    let region = Region::new(GLOBAL);
    for _ in 0..20 {
        render_all(&mut depth, &mut ids);
    }
    let change = region.change();
    assert_eq!(
        (change.allocations, change.reallocations),
        (0, 0),
        "{change:?} over 240 calls"
    );
    // The calls did something: most pixels see the wall.
    assert!(depth.iter().filter(|&&d| d > 0.0).count() > 900);
}
