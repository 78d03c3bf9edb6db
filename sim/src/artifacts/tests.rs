//! Artifact tests: timeline timing and seeding, each kind's mask against what changed and what
//! its event says, regions, thread-count determinism, the motion-blur length against the
//! projected motion, and the degraded thresholds.

use std::sync::OnceLock;

use glam::{Quat, Vec3};

use super::synth::{over_exposure_onset, specular_cos_min, specular_facing, under_exposure_onset};
use super::*;
use crate::camera::{Camera, CameraModel, RayTable};
use crate::mesh::TriMesh;
use crate::pose::Pose;
use crate::raycast::shapes::closed_cylinder;
use crate::render::{
    Appearance, Channels, CpuRenderer, Frame, MucosaTexture, Scene, TextureParams,
};

const SEED: u64 = 42;
const LEN: f32 = 60.0;

fn small_texture() -> MucosaTexture {
    let params = TextureParams {
        along_texels: 128,
        around_texels: 64,
        ..TextureParams::default()
    };
    MucosaTexture::bake(3, &params).expect("bakes")
}

fn camera() -> Camera {
    Camera::default_bronchoscope()
        .scaled(64, 64)
        .expect("valid")
}

/// A 64×64 frame inside a cylinder, the tip 1.5 mm from the wall and turned towards it, with a
/// dim light so that nothing clips: depths from under 2 mm to far down the lumen, bright and dark
/// parts, walls facing the camera. Every stage has something to act on.
fn test_frame() -> &'static Frame {
    static FRAME: OnceLock<Frame> = OnceLock::new();
    FRAME.get_or_init(|| {
        let appearance = Appearance {
            light_power: 20.0,
            ..Appearance::default()
        };
        let scene = Scene::new(
            closed_cylinder(8.0, LEN, 48, 30, 0),
            appearance,
            small_texture(),
        )
        .expect("valid");
        let renderer = CpuRenderer::new(&camera()).expect("valid");
        renderer.render(&scene, &test_pose(), Channels::ALL)
    })
}

/// Where [`test_frame`] was rendered from.
fn test_pose() -> Pose {
    Pose::new(Quat::from_rotation_y(0.5), Vec3::new(6.5, 0.0, 10.0))
}

/// [`test_frame`]'s exposure over `subposes`, warped.
fn warp_test_frame(subposes: &[Pose]) -> Vec<u8> {
    let frame = test_frame();
    let camera = camera();
    warp_exposure(
        &camera.lens(),
        &RayTable::new(&camera),
        &frame.rgb,
        &frame.depth_mm,
        &test_pose(),
        subposes,
    )
}

#[test]
fn test_frame_has_near_far_bright_and_dark_pixels() {
    let f = test_frame();
    let n = f.depth_mm.len() as f32;
    let share = |pred: &dyn Fn(usize) -> bool| {
        (0..f.depth_mm.len()).filter(|p| pred(*p)).count() as f32 / n
    };
    let near = share(&|p| f.depth_mm[p] > 0.0 && f.depth_mm[p] < 2.0);
    let far = share(&|p| f.depth_mm[p] > 10.0);
    let white = share(&|p| f.rgb[p].contains(&255));
    let dark = share(&|p| f.depth_mm[p] > 0.0 && f.rgb[p].iter().all(|c| *c < 40));
    assert!(
        near > 0.05 && far > 0.05 && white < 0.2 && dark > 0.02,
        "near {near} far {far} white {white} dark {dark}"
    );
}

fn input<'a>(camera: &'a Camera, frame: &'a Frame) -> ArtifactInput<'a> {
    ArtifactInput {
        camera,
        frame_index: 7,
        t_s: 0.5,
        seed: SEED,
        clean: frame,
        blurred_rgb: None,
        blur_px: 0.0,
        wall_contact: false,
    }
}

fn active(kind: ArtifactKind, intensity: f32, region: Option<[f32; 4]>) -> ActiveArtifact {
    ActiveArtifact {
        kind,
        intensity,
        region,
        occurrence: 3,
        phase: 0.25,
    }
}

fn pixel_changed(a: &[u8], b: &[u8], p: usize) -> bool {
    a[3 * p..3 * p + 3] != b[3 * p..3 * p + 3]
}

/// The kinds `apply` draws itself (motion blur comes from the caller's sub-frames).
const DRAWN: [ArtifactKind; 9] = [
    ArtifactKind::Bubbles,
    ArtifactKind::Mucus,
    ArtifactKind::Specular,
    ArtifactKind::Overexposure,
    ArtifactKind::Underexposure,
    ArtifactKind::Defocus,
    ArtifactKind::RedOut,
    ArtifactKind::Noise,
    ArtifactKind::Compression,
];

#[test]
fn scripted_events_are_active_on_their_half_open_interval() {
    let mut e = ArtifactEvent::scripted(ArtifactKind::Bubbles, 1.0, 2.0);
    e.intensity = 0.8;
    let schedule = ArtifactSchedule::new(&[e], 10.0, SEED).expect("valid");
    assert_eq!(schedule.occurrence_count(), 1);
    assert!(schedule.active_at(0.999).is_empty());
    let at_start = schedule.active_at(1.0);
    assert_eq!(at_start.len(), 1);
    assert_eq!(at_start[0].kind, ArtifactKind::Bubbles);
    assert_eq!(at_start[0].phase, 0.0);
    assert!((at_start[0].intensity - 0.8).abs() < 1e-6);
    let mid = schedule.active_at(2.0);
    assert!((mid[0].phase - 0.5).abs() < 1e-6);
    assert_eq!(schedule.active_at(2.999).len(), 1);
    assert!(schedule.active_at(3.0).is_empty());
}

#[test]
fn active_lists_are_sorted_by_kind_then_occurrence() {
    let events = [
        ArtifactEvent::scripted(ArtifactKind::Noise, 0.0, 5.0),
        ArtifactEvent::scripted(ArtifactKind::Bubbles, 1.0, 5.0),
        ArtifactEvent::scripted(ArtifactKind::Mucus, 0.5, 5.0),
        ArtifactEvent::scripted(ArtifactKind::Bubbles, 0.0, 5.0),
    ];
    let schedule = ArtifactSchedule::new(&events, 10.0, SEED).expect("valid");
    let kinds: Vec<(ArtifactKind, u32)> = schedule
        .active_at(2.0)
        .iter()
        .map(|a| (a.kind, a.occurrence))
        .collect();
    assert_eq!(
        kinds,
        [
            (ArtifactKind::Bubbles, 1),
            (ArtifactKind::Bubbles, 3),
            (ArtifactKind::Mucus, 2),
            (ArtifactKind::Noise, 0)
        ]
    );
}

#[test]
fn random_rate_gives_the_expected_count_and_is_seeded() {
    let event = ArtifactEvent {
        kind: ArtifactKind::Mucus,
        start_s: None,
        duration_s: 0.5,
        intensity: 0.5,
        region: None,
        rate_per_min: Some(30.0),
    };
    let duration_s = 3600.0;
    let expected = 30.0 * duration_s / 60.0; // 1800; Poisson sd ≈ 42
    let a = ArtifactSchedule::new(std::slice::from_ref(&event), duration_s, SEED).expect("ok");
    let count = a.count_of(ArtifactKind::Mucus) as f64;
    assert!(
        (count - expected).abs() < 5.0 * expected.sqrt(),
        "{count} occurrences, expected about {expected}"
    );
    let again = ArtifactSchedule::new(std::slice::from_ref(&event), duration_s, SEED).expect("ok");
    assert_eq!(a, again);
    let other =
        ArtifactSchedule::new(std::slice::from_ref(&event), duration_s, SEED + 1).expect("ok");
    assert_ne!(a, other);
    // The share of time covered matches 1 − exp(−rate·duration) for a Poisson process.
    let samples = 2000;
    let covered = (0..samples)
        .filter(|i| {
            !a.active_at(f64::from(*i) * duration_s / f64::from(samples))
                .is_empty()
        })
        .count() as f64
        / f64::from(samples);
    let expected_cover = 1.0 - (-0.5f64 * 0.5).exp();
    assert!(
        (covered - expected_cover).abs() < 0.05,
        "covered {covered}, expected {expected_cover}"
    );
}

#[test]
fn bad_events_and_durations_are_named() {
    let good = ArtifactEvent::scripted(ArtifactKind::Noise, 0.0, 1.0);
    let mut bad = good.clone();
    bad.intensity = 2.0;
    let err = ArtifactSchedule::new(&[good.clone(), bad], 10.0, SEED).expect_err("bad");
    assert!(
        matches!(err, ArtifactError::Event { index: 1, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("intensity"), "{err}");
    let late = ArtifactEvent::scripted(ArtifactKind::Noise, 20.0, 1.0);
    let err = ArtifactSchedule::new(&[late], 10.0, SEED).expect_err("after the end");
    assert!(err.to_string().contains("start_s"), "{err}");
    for d in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let err =
            ArtifactSchedule::new(std::slice::from_ref(&good), d, SEED).expect_err("duration");
        assert!(matches!(err, ArtifactError::Duration { .. }), "{d}");
    }
}

#[test]
fn shutter_lengthens_with_motion_blur_intensity() {
    let mut blur = ArtifactEvent::scripted(ArtifactKind::MotionBlur, 1.0, 1.0);
    blur.intensity = 0.6;
    let schedule = ArtifactSchedule::new(&[blur], 5.0, SEED).expect("valid");
    let fps = 15.0;
    assert_eq!(schedule.shutter_s(0.5, 0.005, fps), 0.005);
    assert!((schedule.shutter_s(1.5, 0.005, fps) - 0.6 / fps).abs() < 1e-7);
    // A base shutter longer than the event's keeps the base.
    assert_eq!(schedule.shutter_s(1.5, 0.05, fps), 0.05);
    assert_eq!(schedule.shutter_s(1.5, 0.005, 0.0), 0.005);
}

#[test]
fn srgb_round_trip_is_exact() {
    let lut = super::blur::srgb_to_linear_lut();
    for b in 0..=255u8 {
        assert_eq!(super::blur::encode(lut[b as usize]), b, "byte {b}");
    }
}

#[test]
fn subframes_average_in_linear_light() {
    let black = [0u8; 12];
    let white = [255u8; 12];
    let avg = accumulate_subframes(&[&black, &white], 2, 2);
    // Half of full linear light is sRGB 0.7354 → 188, not the 128 of a byte average.
    assert_eq!(avg, vec![188u8; 12]);
    let same = accumulate_subframes(&[&white, &white, &white], 2, 2);
    assert_eq!(same, white.to_vec());
    assert_eq!(accumulate_subframes(&[], 2, 2), vec![0u8; 12]);
}

/// Each kind alone: its bit is set somewhere, no other bit is, and the artifact frame differs
/// from the clean one exactly where the bit is set (noise and compression: set everywhere).
#[test]
fn each_kind_changes_pixels_only_within_its_mask() {
    let camera = camera();
    let frame = test_frame();
    let clean = frame.rgb.as_flattened();
    let input = input(&camera, frame);
    for kind in DRAWN {
        let out = apply(&input, &[active(kind, 0.8, None)]);
        let bit = kind.mask_bit();
        assert_eq!(out.kinds, vec![kind]);
        let mut set = 0;
        for p in 0..frame.depth_mm.len() {
            let m = out.mask[p];
            assert_eq!(m & !bit, 0, "{kind:?}: foreign bit at {p}");
            let changed = pixel_changed(clean, &out.rgb, p);
            if matches!(kind, ArtifactKind::Noise | ArtifactKind::Compression) {
                assert_eq!(m, bit, "{kind:?} marks every pixel");
            } else {
                assert_eq!(changed, m != 0, "{kind:?}: pixel {p} changed={changed}");
            }
            set += usize::from(m != 0);
        }
        assert!(set > 20, "{kind:?} marked only {set} pixels");
        assert!(out.rgb != clean, "{kind:?} changed nothing");
    }
}

#[test]
fn all_kinds_together_change_only_masked_pixels() {
    let camera = camera();
    let frame = test_frame();
    let clean = frame.rgb.as_flattened();
    let all: Vec<ActiveArtifact> = DRAWN.iter().map(|k| active(*k, 0.7, None)).collect();
    let out = apply(&input(&camera, frame), &all);
    for p in 0..frame.depth_mm.len() {
        if out.mask[p] == 0 {
            assert!(!pixel_changed(clean, &out.rgb, p), "pixel {p}");
        }
    }
    assert_eq!(out.kinds, DRAWN.to_vec());
}

/// Three regions (the lower middle, the right half where the near wall is, the left half): nothing changes
/// outside them, and each kind draws inside at least one.
#[test]
fn regions_limit_every_kind_that_takes_one() {
    let camera = camera();
    let frame = test_frame();
    let clean = frame.rgb.as_flattened();
    let (w, h) = (frame.width as usize, frame.height as usize);
    for kind in DRAWN.into_iter().filter(|k| k.takes_region()) {
        let mut inside = 0;
        for region in [
            [0.25f32, 0.5, 0.75, 1.0],
            [0.5, 0.0, 1.0, 1.0],
            [0.0, 0.0, 0.5, 1.0],
        ] {
            let out = apply(&input(&camera, frame), &[active(kind, 1.0, Some(region))]);
            for v in 0..h {
                for u in 0..w {
                    let p = v * w + u;
                    let x = (u as f32 + 0.5) / w as f32;
                    let y = (v as f32 + 0.5) / h as f32;
                    let within = x >= region[0] && x < region[2] && y >= region[1] && y < region[3];
                    if !within {
                        assert_eq!(out.mask[p], 0, "{kind:?} outside {region:?} at ({u}, {v})");
                        assert!(!pixel_changed(clean, &out.rgb, p), "{kind:?} at ({u}, {v})");
                    } else {
                        inside += usize::from(out.mask[p] != 0);
                    }
                }
            }
        }
        assert!(inside > 0, "{kind:?} drew nothing in its regions");
    }
}

/// Masks cover what the event says: highlights only where the wall faces the camera, defocus
/// only closer than the focus limit, exposure only on pixels bright or dark enough.
#[test]
fn masks_follow_each_kinds_physics() {
    let camera = camera();
    let frame = test_frame();
    let lut = super::blur::srgb_to_linear_lut();
    let rays = RayTable::new(&camera);
    let input = input(&camera, frame);
    let s = 0.8;
    let bright = |p: usize| {
        let c = frame.rgb[p];
        c.iter().map(|b| lut[*b as usize]).fold(0.0f32, f32::max)
    };

    let spec = apply(&input, &[active(ArtifactKind::Specular, s, None)]);
    let defocus = apply(&input, &[active(ArtifactKind::Defocus, s, None)]);
    let over = apply(&input, &[active(ArtifactKind::Overexposure, s, None)]);
    let under = apply(&input, &[active(ArtifactKind::Underexposure, s, None)]);
    let mut counts = [0usize; 4];
    for p in 0..frame.depth_mm.len() {
        let n = Vec3::from_array(frame.normals_camera[p]);
        if spec.mask[p] != 0 {
            counts[0] += 1;
            let facing = specular_facing(n, rays.dirs_camera[p], frame.depth_mm[p]);
            assert!(facing.is_some_and(|f| f > specular_cos_min(s)), "{p}");
            // Highlights saturate: the brightest channel is (nearly) clipped where strong.
        }
        if defocus.mask[p] != 0 {
            counts[1] += 1;
            let d = frame.depth_mm[p];
            assert!(d > 0.0 && d < FOCUS_NEAR_MM, "defocus at depth {d}");
            assert!(defocus_radius_px(d, s, 64.0) > 1.0);
            assert!(defocus_radius_px(d, 0.0, 64.0) == 0.0);
        }
        if over.mask[p] != 0 {
            counts[2] += 1;
            assert!(bright(p) >= over_exposure_onset(s) * 0.999, "{p}");
        }
        if under.mask[p] != 0 {
            counts[3] += 1;
            assert!(bright(p) <= under_exposure_onset(s) * 1.001, "{p}");
        }
    }
    assert!(counts.iter().all(|c| *c > 0), "{counts:?}");
    // Highlights clip: some pixel reaches full white.
    assert!(spec.rgb.chunks(3).any(|c| c == [255, 255, 255]));
    // Overexposure clips too; underexposure sinks pixels to black.
    assert!(over.rgb.chunks(3).any(|c| c == [255, 255, 255]));
    assert!(
        under
            .rgb
            .chunks(3)
            .zip(&frame.rgb)
            .any(|(c, orig)| c == [0, 0, 0] && *orig != [0, 0, 0])
    );
}

#[test]
fn wall_contact_forces_red_out_and_degrades() {
    let camera = camera();
    let frame = test_frame();
    let mut inp = input(&camera, frame);
    inp.wall_contact = true;
    let out = apply(&inp, &[]);
    assert_eq!(out.kinds, vec![ArtifactKind::RedOut]);
    assert!(out.degraded);
    let bit = ArtifactKind::RedOut.mask_bit();
    let marked = out.mask.iter().filter(|m| **m == bit).count();
    assert!(marked as f32 > 0.9 * out.mask.len() as f32, "{marked}");
    // Red dominates wherever the view is lit.
    let reddish = out
        .rgb
        .chunks(3)
        .filter(|c| c[0] > 60 && c[0] > 2 * c[1] && c[0] > 2 * c[2])
        .count();
    assert!(reddish as f32 > 0.8 * out.mask.len() as f32, "{reddish}");
    let plain = apply(&input(&camera, frame), &[]);
    assert!(!plain.degraded);
    assert!(plain.mask.iter().all(|m| *m == 0));
    assert_eq!(plain.rgb, frame.rgb.as_flattened());
}

#[test]
fn motion_blur_bit_marks_where_the_blurred_frame_differs() {
    let camera = camera();
    let frame = test_frame();
    let clean = frame.rgb.as_flattened();
    // A stand-in for accumulated sub-frames: the clean frame with one band changed.
    let mut blurred = clean.to_vec();
    for b in &mut blurred[3 * 64 * 10..3 * 64 * 20] {
        *b = b.saturating_add(9);
    }
    let mut inp = input(&camera, frame);
    inp.blurred_rgb = Some(&blurred);
    let out = apply(&inp, &[active(ArtifactKind::MotionBlur, 1.0, None)]);
    assert_eq!(out.rgb, blurred);
    let bit = ArtifactKind::MotionBlur.mask_bit();
    for p in 0..frame.depth_mm.len() {
        assert_eq!(out.mask[p] == bit, pixel_changed(clean, &blurred, p), "{p}");
    }
    assert_eq!(out.kinds, vec![ArtifactKind::MotionBlur]);
}

#[test]
fn occurrences_persist_across_frames_and_differ_between_occurrences() {
    let camera = camera();
    let frame = test_frame();
    for kind in [ArtifactKind::Bubbles, ArtifactKind::Mucus] {
        let at = |occurrence: u32, phase: f32, frame_index: u64| {
            let mut inp = input(&camera, frame);
            inp.frame_index = frame_index;
            let a = ActiveArtifact {
                phase,
                occurrence,
                ..active(kind, 0.8, None)
            };
            apply(&inp, &[a]).mask
        };
        let overlap = |a: &[u16], b: &[u16]| {
            let both = a
                .iter()
                .zip(b)
                .filter(|(x, y)| **x != 0 && **y != 0)
                .count();
            let either = a
                .iter()
                .zip(b)
                .filter(|(x, y)| **x != 0 || **y != 0)
                .count();
            both as f32 / either.max(1) as f32
        };
        // Same occurrence, same phase, another frame: the same drawing.
        assert_eq!(at(3, 0.2, 1), at(3, 0.2, 2), "{kind:?}");
        // A little later in the occurrence: mostly the same pixels (slow drift).
        let iou = overlap(&at(3, 0.2, 1), &at(3, 0.25, 2));
        assert!(iou > 0.6, "{kind:?} drifted too fast: IoU {iou}");
        // Another occurrence: another drawing.
        let iou = overlap(&at(3, 0.2, 1), &at(4, 0.2, 1));
        assert!(iou < 0.9, "{kind:?} occurrences look alike: IoU {iou}");
    }
}

#[test]
fn noise_is_seeded_per_frame() {
    let camera = camera();
    let frame = test_frame();
    let noise = [active(ArtifactKind::Noise, 0.8, None)];
    let mut inp = input(&camera, frame);
    let a = apply(&inp, &noise).rgb;
    assert_eq!(a, apply(&inp, &noise).rgb);
    inp.frame_index += 1;
    assert_ne!(a, apply(&inp, &noise).rgb);
    inp.frame_index -= 1;
    inp.seed += 1;
    assert_ne!(a, apply(&inp, &noise).rgb);
}

#[test]
fn apply_is_identical_at_one_and_two_threads() {
    let camera = camera();
    let frame = test_frame();
    let mut all: Vec<ActiveArtifact> = DRAWN.iter().map(|k| active(*k, 0.6, None)).collect();
    all.push(active(
        ArtifactKind::Bubbles,
        0.9,
        Some([0.0, 0.0, 0.5, 0.5]),
    ));
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool")
            .install(|| apply(&input(&camera, frame), &all))
    };
    let one = run(1);
    let two = run(2);
    assert_eq!(one, two);
    let three = run(3);
    assert_eq!(one, three);
}

#[test]
fn compression_quantises_in_8x8_blocks() {
    let camera = camera();
    let frame = test_frame();
    let clean = frame.rgb.as_flattened();
    let err = |s: f32| {
        let out = apply(
            &input(&camera, frame),
            &[active(ArtifactKind::Compression, s, None)],
        );
        out.rgb
            .iter()
            .zip(clean)
            .map(|(a, b)| (f64::from(*a) - f64::from(*b)).abs())
            .sum::<f64>()
            / clean.len() as f64
    };
    let mild = err(0.1);
    let strong = err(1.0);
    assert!(mild < strong, "mild {mild}, strong {strong}");
    assert!(
        mild < 3.0,
        "quality {} is nearly lossless: {mild}",
        jpeg_quality(0.1)
    );
    // A flat image survives compression exactly: only the DC term, which quantises cleanly
    // when it is a multiple of the step.
    let flat = Frame {
        width: 16,
        height: 16,
        rgb: vec![[128, 128, 128]; 256],
        depth_mm: vec![10.0; 256],
        normals_camera: vec![[0.0, 0.0, -1.0]; 256],
        branch_ids: vec![0; 256],
    };
    let cam16 = camera.scaled(16, 16).expect("valid");
    let out = apply(
        &input(&cam16, &flat),
        &[active(ArtifactKind::Compression, 1.0, None)],
    );
    assert_eq!(out.rgb, vec![128u8; 256 * 3]);
}

#[test]
fn degraded_thresholds() {
    let t = DegradedThresholds::default();
    let n = 1000;
    let bubbles = ArtifactKind::Bubbles.mask_bit();
    let mut mask = vec![0u16; n];
    assert!(!is_degraded(&mask, 0.0, &t));
    assert!(!is_degraded(&mask, t.max_blur_px - 0.01, &t));
    assert!(is_degraded(&mask, t.max_blur_px, &t));
    // Just under and at the occluded share.
    let limit = (t.max_occluded_fraction * n as f32).ceil() as usize;
    mask[..limit - 1].fill(bubbles);
    assert!(!is_degraded(&mask, 0.0, &t));
    mask[limit - 1] = bubbles;
    assert!(is_degraded(&mask, 0.0, &t));
    // Noise, compression, specular and motion blur everywhere never degrade.
    let harmless = ArtifactKind::Noise.mask_bit()
        | ArtifactKind::Compression.mask_bit()
        | ArtifactKind::Specular.mask_bit()
        | ArtifactKind::MotionBlur.mask_bit();
    assert!(!is_degraded(&vec![harmless; n], 0.0, &t));
    for kind in [
        ArtifactKind::Mucus,
        ArtifactKind::Overexposure,
        ArtifactKind::Underexposure,
        ArtifactKind::Defocus,
        ArtifactKind::RedOut,
    ] {
        assert!(is_degraded(&vec![kind.mask_bit(); n], 0.0, &t), "{kind:?}");
    }
    assert!(!is_degraded(&[], 0.0, &t));
}

// ---------------------------------------------------------------------------------------------
// Motion blur length

const PLANE_Z_MM: f32 = 20.0;

/// A textured plane at z = 20 mm facing the camera at the origin, wide enough for the view.
fn plane_scene(texture: MucosaTexture) -> Scene {
    let half = 40.0f32;
    let corners = [
        Vec3::new(-half, -half, PLANE_Z_MM),
        Vec3::new(half, -half, PLANE_Z_MM),
        Vec3::new(-half, half, PLANE_Z_MM),
        Vec3::new(half, half, PLANE_Z_MM),
    ];
    // Texture coordinates: x along (mm), y around at the texture's 6 mm reference radius.
    let coords = corners.map(|c| [c.x + half, (c.y + half) / 6.0]);
    let mesh = TriMesh {
        positions_mm: corners.to_vec(),
        normals: vec![Vec3::Z; 4],
        branch_ids: vec![0; 4],
        surface_coords: coords.to_vec(),
        triangles: vec![[0, 1, 2], [1, 3, 2]],
    };
    // No highlights or vignetting and a low exposure (the tone curve nearly linear), so the image
    // is the texture times a smooth illumination that moves with the camera.
    let appearance = Appearance {
        specular_strength: 0.0,
        vignetting: 0.0,
        exposure: 0.3,
        ..Appearance::default()
    };
    Scene::new(mesh, appearance, texture).expect("valid")
}

fn pinhole(size: u32, f_px: f64) -> Camera {
    Camera {
        model: CameraModel::Opencv,
        width: size,
        height: size,
        fx: f_px,
        fy: f_px,
        cx: 0.5 * f64::from(size) - 0.5,
        cy: 0.5 * f64::from(size) - 0.5,
        distortion: vec![0.0; 5],
        fps: 15.0,
        near_mm: 0.1,
        far_mm: 200.0,
    }
}

#[test]
fn blur_length_matches_the_analytic_projected_motion() {
    let camera = pinhole(96, 96.0);
    let renderer = CpuRenderer::new(&camera).expect("valid");
    let scene = plane_scene(MucosaTexture::flat());
    let open = Pose::IDENTITY;
    let dx_mm = 2.5;
    let close = Pose::new(Quat::IDENTITY, Vec3::new(dx_mm, 0.0, 0.0));
    let frame = renderer.render(&scene, &open, Channels::DEPTH);
    let measured = blur_length_px(&camera, &frame.depth_mm, &open, &close);
    let analytic = camera.fx as f32 * dx_mm / PLANE_Z_MM; // 12 px
    assert!(
        (measured - analytic).abs() < 0.01 * analytic,
        "{measured} px vs {analytic} px"
    );
    // A pure rotation about the optical axis moves pixels by their distance from the centre
    // times the angle; the median over the square image is about 0.38·width·angle.
    let roll = Pose::new(Quat::from_rotation_z(0.05), Vec3::ZERO);
    let r = blur_length_px(&camera, &frame.depth_mm, &open, &roll);
    assert!(r > 0.3 * 96.0 * 0.05 && r < 0.45 * 96.0 * 0.05, "{r}");
    assert_eq!(blur_length_px(&camera, &frame.depth_mm, &open, &open), 0.0);
}

/// Renders sub-frames along a sideways move, accumulates them, and finds the streak length as
/// the box-blur length of the sharp first sub-frame that best explains the blurred frame; it
/// must match `blur_length_px` within 10 %.
///
/// The light moves with the camera, so its falloff stays put in the image while the texture
/// slides: both frames are divided by a render of the untextured plane (the illumination alone)
/// before comparing.
#[test]
fn blur_streak_in_accumulated_renders_matches_blur_length() {
    let size = 96u32;
    let camera = pinhole(size, 96.0);
    let renderer = CpuRenderer::new(&camera).expect("valid");
    let scene = plane_scene(small_texture());
    let dx_mm = 2.5f32;
    let subframes = 13;
    let poses: Vec<Pose> = (0..subframes)
        .map(|k| {
            let t = k as f32 / (subframes - 1) as f32;
            Pose::new(Quat::IDENTITY, Vec3::new(dx_mm * t, 0.0, 0.0))
        })
        .collect();
    let frames: Vec<Frame> = poses
        .iter()
        .map(|p| renderer.render(&scene, p, Channels::ALL))
        .collect();
    let rgb: Vec<&[u8]> = frames.iter().map(|f| f.rgb.as_flattened()).collect();
    let blurred = accumulate_subframes(&rgb, size, size);
    let expected = blur_length_px(
        &camera,
        &frames[0].depth_mm,
        &poses[0],
        &poses[subframes - 1],
    );
    let light = renderer.render(
        &plane_scene(MucosaTexture::flat()),
        &poses[0],
        Channels::ALL,
    );

    let lut = super::blur::srgb_to_linear_lut();
    let w = size as usize;
    let light: Vec<f32> = light
        .rgb
        .as_flattened()
        .iter()
        .map(|b| lut[*b as usize].max(1e-4))
        .collect();
    let sharp: Vec<f32> = rgb[0]
        .iter()
        .zip(&light)
        .map(|(b, l)| lut[*b as usize] / l)
        .collect();
    let blurred_lin: Vec<f32> = blurred
        .iter()
        .zip(&light)
        .map(|(b, l)| lut[*b as usize] / l)
        .collect();
    // Sample the sharp frame at fractional u (linear interpolation along the row).
    let at = |u: f32, v: usize, c: usize| {
        let u0 = u.floor() as usize;
        let f = u - u0 as f32;
        let a = sharp[3 * (v * w + u0) + c];
        let b = sharp[3 * (v * w + u0 + 1) + c];
        a + (b - a) * f
    };
    let error = |length_px: f32| {
        let mut e = 0.0f64;
        for v in 20..76 {
            for u in 10..60 {
                for c in 0..3 {
                    // The camera moves +x, so the scene slides towards −u: sub-frame k shows at
                    // u what the first showed at u + k·L/(N−1).
                    let mut m = 0.0;
                    for k in 0..subframes {
                        m += at(
                            u as f32 + length_px * k as f32 / (subframes - 1) as f32,
                            v,
                            c,
                        );
                    }
                    let d = m / subframes as f32 - blurred_lin[3 * (v * w + u) + c];
                    e += f64::from(d * d);
                }
            }
        }
        e
    };
    let (best, _) = (0..=300)
        .map(|i| i as f32 * 0.1)
        .map(|l| (l, error(l)))
        .fold(
            (0.0, f64::INFINITY),
            |acc, x| if x.1 < acc.1 { x } else { acc },
        );
    assert!(expected > 10.0, "{expected}");
    assert!(
        (best - expected).abs() <= 0.1 * expected,
        "streak {best} px vs blur_length_px {expected} px"
    );
    // The fit is sharp: no blur, or twice the blur, explains the frame much worse.
    assert!(error(0.0) > 3.0 * error(best) && error(2.0 * expected) > 3.0 * error(best));
}

/// Sub-frame poses of a sideways move of `dx_mm` over the shutter, centred on the frame's pose.
fn sideways_subposes(dx_mm: f32, subframes: usize) -> Vec<Pose> {
    (0..subframes)
        .map(|k| {
            let f = k as f32 / (subframes - 1) as f32 - 0.5;
            Pose::new(Quat::IDENTITY, Vec3::new(dx_mm * f, 0.0, 0.0))
        })
        .collect()
}

/// A fronto-parallel plane and a sideways move: every point's flow is the same, so each warped
/// sub-frame is the clean frame shifted by a known amount, and the warp must give their mean.
#[test]
fn warped_exposure_of_a_sideways_move_is_the_mean_of_shifted_frames() {
    let size = 96u32;
    let camera = pinhole(size, 96.0);
    let rays = RayTable::new(&camera);
    let clean = CpuRenderer::new(&camera).expect("valid").render(
        &plane_scene(small_texture()),
        &Pose::IDENTITY,
        Channels::ALL,
    );
    let subframes = 5;
    let dx_mm = 1.5f32;
    let subposes = sideways_subposes(dx_mm, subframes);
    let warped = warp_exposure(
        &camera.lens(),
        &rays,
        &clean.rgb,
        &clean.depth_mm,
        &Pose::IDENTITY,
        &subposes,
    );
    // Sub-frame k shows at u what the clean frame shows at u + shift_k: the camera moves +x,
    // so the scene slides towards −u.
    let shift_px = |k: usize| {
        camera.fx as f32 * dx_mm * (k as f32 / (subframes - 1) as f32 - 0.5) / PLANE_Z_MM
    };
    assert!((shift_px(subframes - 1) - shift_px(0) - 7.2).abs() < 1e-4);
    // The blur length the frame records is that motion (the issue asks for 10 %).
    let blur = blur_length_px(
        &camera,
        &clean.depth_mm,
        &subposes[0],
        &subposes[subframes - 1],
    );
    assert!((blur - 7.2).abs() < 0.1 * 7.2, "{blur} px");
    let lut = super::blur::srgb_to_linear_lut();
    let w = size as usize;
    let lin = |u: usize, v: usize, c: usize| lut[clean.rgb[v * w + u][c] as usize];
    let mut worst = 0;
    for v in 0..w {
        for u in 8..w - 8 {
            for c in 0..3 {
                let mut sum = 0.0f32;
                for k in 0..subframes {
                    let x = u as f32 + shift_px(k);
                    let (u0, f) = (x.floor() as usize, x - x.floor());
                    sum += lin(u0, v, c) * (1.0 - f) + lin(u0 + 1, v, c) * f;
                }
                let want = super::blur::encode(sum / subframes as f32);
                worst = worst.max(want.abs_diff(warped[3 * (v * w + u) + c]));
            }
        }
    }
    assert!(worst <= 1, "largest difference {worst}/255");
    let sharp: Vec<u8> = clean.rgb.iter().flatten().copied().collect();
    assert_ne!(warped, sharp, "a 7-px move must blur the frame");
}

#[test]
fn warped_exposure_at_the_frames_own_pose_is_the_clean_frame() {
    assert_eq!(
        warp_test_frame(&[test_pose(); 3]),
        test_frame().rgb.as_flattened()
    );
}

/// The warped and the rendered exposure of a move inside a cylinder (128×128 bronchoscope
/// camera), as mean |Δ| over the bytes: (warped vs rendered, sharp vs rendered, blur px).
fn warp_against_render(step: impl Fn(f32) -> Pose) -> (f64, f64, f32) {
    let camera = Camera::default_bronchoscope()
        .scaled(128, 128)
        .expect("valid");
    let renderer = CpuRenderer::new(&camera).expect("valid");
    let scene = Scene::new(
        closed_cylinder(8.0, LEN, 96, 60, 0),
        Appearance::default(),
        small_texture(),
    )
    .expect("valid");
    let pose = Pose::new(Quat::from_rotation_y(0.25), Vec3::new(3.0, 0.0, 12.0));
    let subposes: Vec<Pose> = (0..7)
        .map(|k| pose.compose(&step(k as f32 / 6.0 - 0.5)))
        .collect();
    let clean = renderer.render(&scene, &pose, Channels::ALL);
    let frames: Vec<Frame> = subposes
        .iter()
        .map(|p| renderer.render(&scene, p, Channels::ALL))
        .collect();
    let views: Vec<&[u8]> = frames.iter().map(|f| f.rgb.as_flattened()).collect();
    let rendered = accumulate_subframes(&views, camera.width, camera.height);
    let warped = warp_exposure(
        &camera.lens(),
        renderer.rays(),
        &clean.rgb,
        &clean.depth_mm,
        &pose,
        &subposes,
    );
    let mean_diff = |a: &[u8], b: &[u8]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| f64::from(x.abs_diff(*y)))
            .sum::<f64>()
            / a.len() as f64
    };
    let blur = blur_length_px(
        &camera,
        &clean.depth_mm,
        &subposes[0],
        &subposes[subposes.len() - 1],
    );
    (
        mean_diff(&warped, &rendered),
        mean_diff(clean.rgb.as_flattened(), &rendered),
        blur,
    )
}

/// A turn about the tip moves neither the light nor the eye, so the shading stays; what the
/// warp cannot match is the resampling of the texture between pixel centres and the vignetting,
/// which stays with the sensor but moves with the scene in the warp. Measured: 0.305/255
/// against the sharp frame's 2.077/255.
#[test]
fn warped_exposure_of_a_turn_matches_rendered_sub_frames() {
    let (warp_err, sharp_err, blur) = warp_against_render(|f| {
        Pose::new(
            Quat::from_rotation_x(0.06 * f) * Quat::from_rotation_y(0.04 * f),
            Vec3::ZERO,
        )
    });
    assert!(blur > 4.0, "the exposure must blur: {blur} px");
    assert!(
        warp_err < 0.2 * sharp_err,
        "warped {warp_err:.3}/255 vs sharp {sharp_err:.3}/255 from the rendered exposure"
    );
}

/// Moving forward and sideways while turning, the light moves with the tip: the warp keeps the
/// clean frame's shading, so it differs more, but still far less than the sharp frame does.
/// Measured: 0.391/255 against the sharp frame's 1.259/255.
#[test]
fn warped_exposure_of_a_move_is_close_to_rendered_sub_frames() {
    let (warp_err, sharp_err, blur) = warp_against_render(|f| {
        Pose::new(
            Quat::from_rotation_x(0.03 * f) * Quat::from_rotation_y(0.02 * f),
            Vec3::new(0.3 * f, 0.2 * f, 1.5 * f),
        )
    });
    assert!(blur > 3.0, "the exposure must blur: {blur} px");
    assert!(
        warp_err < 0.4 * sharp_err && warp_err < 1.0,
        "warped {warp_err:.3}/255 vs sharp {sharp_err:.3}/255 from the rendered exposure"
    );
}

#[test]
fn warped_exposure_is_identical_at_one_and_three_threads() {
    let subposes: Vec<Pose> = sideways_subposes(0.8, 4)
        .iter()
        .map(|s| test_pose().compose(s))
        .collect();
    let in_pool = |threads| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool")
            .install(|| warp_test_frame(&subposes))
    };
    let one = in_pool(1);
    assert_eq!(one, in_pool(3));
    assert_ne!(
        one,
        test_frame().rgb.as_flattened(),
        "the move must blur the frame"
    );
}

#[test]
fn blur_length_from_rays_equals_blur_length() {
    let frame = test_frame();
    let camera = camera();
    let rays = RayTable::new(&camera);
    let open = test_pose();
    for close in [
        open.compose(&Pose::new(
            Quat::from_rotation_x(0.04),
            Vec3::new(0.4, 0.1, 1.0),
        )),
        open.compose(&Pose::new(Quat::from_rotation_z(0.1), Vec3::ZERO)),
        open,
    ] {
        let want = blur_length_px(&camera, &frame.depth_mm, &open, &close);
        let got = blur_length_px_from_rays(&camera.lens(), &rays, &frame.depth_mm, &open, &close);
        assert_eq!(got.to_bits(), want.to_bits(), "{got} vs {want}");
    }
}

/// Pixels that saw nothing (here the corners past the bronchoscope lens's valid region) keep
/// their bytes, and the wall pixels beside them are not darkened by their black.
#[test]
fn warped_exposure_leaves_what_saw_nothing_and_does_not_darken_its_edge() {
    let frame = test_frame();
    // A pan: the scene slides sideways across the corners' edge.
    let subposes: Vec<Pose> = (0..5)
        .map(|k| {
            let f = k as f32 / 4.0 - 0.5;
            test_pose().compose(&Pose::new(Quat::from_rotation_y(0.2 * f), Vec3::ZERO))
        })
        .collect();
    let warped = warp_test_frame(&subposes);
    let w = camera().width as usize;
    let sees = |i: usize| frame.depth_mm[i] > 0.0;
    let nothing: Vec<usize> = (0..w * w).filter(|&i| !sees(i)).collect();
    assert!(
        nothing.len() > 20,
        "the corners see nothing: {}",
        nothing.len()
    );
    for &i in &nothing {
        assert_eq!(warped[3 * i..3 * i + 3], frame.rgb[i], "pixel {i}");
    }
    // Wall pixels with a blind 4-neighbour: their brightness stays (measured 328.5 against
    // 328.75, the sum of a pixel's bytes), where lending the black darkened them to 286.6.
    let edge: Vec<usize> = (0..w * w)
        .filter(|&i| {
            let (u, v) = (i % w, i / w);
            sees(i)
                && [(0, 1), (2, 1), (1, 0), (1, 2)].iter().any(|&(du, dv)| {
                    let (x, y) = ((u + du).wrapping_sub(1), (v + dv).wrapping_sub(1));
                    x < w && y < w && !sees(y * w + x)
                })
        })
        .collect();
    assert!(edge.len() > 10, "{} edge pixels", edge.len());
    let mean = |bytes: &[u8]| {
        edge.iter()
            .map(|&i| {
                bytes[3 * i..3 * i + 3]
                    .iter()
                    .map(|&b| f64::from(b))
                    .sum::<f64>()
            })
            .sum::<f64>()
            / edge.len() as f64
    };
    let (after, before) = (mean(&warped), mean(frame.rgb.as_flattened()));
    assert!(
        after > 0.95 * before,
        "edge brightness {after:.1} against {before:.1}"
    );
}
