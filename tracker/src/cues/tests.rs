//! Tests of the perturbed cues and of the cue-quality figures.
//!
//! The calibration fixture is a grown adult airway (seed 7) meshed at a coarse 0.9 mm voxel,
//! seen by the default bronchoscope scaled to [`FRAME_PX`]² from poses along the trachea → RMB →
//! RIB centerlines, looking down the lumen; true depth from [`DepthRenderer`] and labels from
//! [`frame_labels`]. It is built once per test binary.

use std::sync::OnceLock;

use bronchosim::anatomy::{AirwayTree, TreeParams, grow};
use bronchosim::artifacts::ArtifactKind;
use bronchosim::camera::Camera;
use bronchosim::labels::{FrameLabels, LandmarkLabel, LandmarkSet, frame_labels};
use bronchosim::mesh::{self, MeshParams};
use bronchosim::pose::Pose;
use bronchosim::render::{Appearance, DepthRenderer, MucosaTexture, Scene};
use glam::Vec3;

use super::*;

/// Frame size of the fixture: small enough for debug tests; the depth cue is still emitted at
/// the network's 378×378, so blur and resampling act as at full size.
const FRAME_PX: u32 = 128;

/// Number of poses along the route.
const STATIONS: usize = 30;

struct TruthFrame {
    depth_mm: Vec<f32>,
    labels: FrameLabels,
}

struct Fixture {
    tree: AirwayTree,
    frames: Vec<TruthFrame>,
}

/// Points along a polyline at arc length `s` (clamped to its ends).
fn at_arc(points: &[Vec3], cumulative: &[f32], s: f32) -> Vec3 {
    let last = points.len() - 1;
    let s = s.clamp(0.0, cumulative[last]);
    let k = cumulative.partition_point(|&c| c < s).clamp(1, last);
    let span = (cumulative[k] - cumulative[k - 1]).max(1e-6);
    points[k - 1].lerp(points[k], (s - cumulative[k - 1]) / span)
}

fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let tree = grow(&TreeParams::adult(), 7).expect("the adult preset grows");
        let params = MeshParams {
            voxel_mm: 0.9,
            ..MeshParams::default()
        };
        let mesh = mesh::build(&tree, &params).expect("the grown tree meshes");
        let scene =
            Scene::new(mesh, Appearance::default(), MucosaTexture::flat()).expect("valid scene");
        let camera = Camera::default_bronchoscope()
            .scaled(FRAME_PX, FRAME_PX)
            .expect("valid camera");
        let renderer = DepthRenderer::new(&camera).expect("valid renderer");
        let landmarks = LandmarkSet::new(&tree);
        let all = LandmarkSet::all_branches(&tree);
        let mut route: Vec<Vec3> = Vec::new();
        for name in ["Trachea", "RMB", "RIB"] {
            let b = tree.branch_by_name(name).expect("route branch exists");
            let skip = usize::from(!route.is_empty());
            route.extend(b.points_mm.iter().skip(skip));
        }
        let mut cumulative = vec![0.0f32];
        for w in route.windows(2) {
            let last = cumulative.last().copied().unwrap_or(0.0);
            cumulative.push(last + w[0].distance(w[1]));
        }
        let total = cumulative.last().copied().unwrap_or(0.0);
        let frames = (0..STATIONS)
            .map(|k| {
                let s = 5.0 + (total - 20.0) * k as f32 / (STATIONS - 1) as f32;
                let eye = at_arc(&route, &cumulative, s);
                let ahead = at_arc(&route, &cumulative, s + 10.0);
                let pose = Pose::looking(eye, ahead - eye, Vec3::Y)
                    .or_else(|| Pose::looking(eye, ahead - eye, Vec3::X))
                    .expect("a forward direction");
                let mut depth_mm = vec![0.0; renderer.pixel_count()];
                renderer
                    .render(&scene, &pose, &mut depth_mm, None)
                    .expect("buffer sized");
                let labels =
                    frame_labels(&tree, &landmarks, &all, &camera, &scene.bvh, &pose, None);
                TruthFrame { depth_mm, labels }
            })
            .collect();
        Fixture { tree, frames }
    })
}

fn truth(frame: &TruthFrame) -> CueTruth<'_> {
    CueTruth {
        depth_mm: &frame.depth_mm,
        labels: &frame.labels,
        artifact_mask: &[],
        blur_px: 0.0,
        degraded: false,
    }
}

fn input(index: usize, truth: Option<CueTruth<'_>>) -> CueInput<'_> {
    CueInput {
        index,
        t_s: index as f64 / 15.0,
        clip: &[],
        truth,
    }
}

/// Runs a fresh source over the fixture's frames `repeats` times (frame indices continue), and
/// returns the quality.
fn measure(params: &PerturbedCueParams, seed: u64, repeats: usize) -> CueQuality {
    let fx = fixture();
    let mut source = PerturbedCues::new(params, FRAME_PX, FRAME_PX, seed)
        .expect("valid params")
        .with_tree(&fx.tree);
    let mut quality = CueQuality::new();
    for r in 0..repeats {
        for (k, frame) in fx.frames.iter().enumerate() {
            let t = truth(frame);
            let cues = source
                .cues(&input(r * fx.frames.len() + k, Some(t)))
                .expect("cues");
            quality.add_frame(&cues, &t, FRAME_PX, FRAME_PX);
        }
    }
    quality
}

/// Parameters with every perturbation off: the cue is the true depth, resampled and mapped.
fn exact() -> PerturbedCueParams {
    let mut p = PerturbedCueParams::default();
    let d = &mut p.depth;
    d.scale_drift = 0.0;
    d.shift_drift = 0.0;
    d.warp_amplitude = 0.0;
    d.blur_px = 0.0;
    d.noise = 0.0;
    d.hole_fraction = 0.0;
    p
}

fn label(branch: &str, visible: bool, u: f32, v: f32) -> LandmarkLabel {
    LandmarkLabel {
        branch: branch.to_owned(),
        visible,
        u,
        v,
    }
}

fn labels(landmarks: Vec<LandmarkLabel>) -> FrameLabels {
    FrameLabels {
        branch: None,
        landmarks,
        visible_branches: Vec::new(),
    }
}

/// Bit patterns of a cue's depth values, so that NaN holes compare equal.
fn depth_bits(cues: &Cues) -> Option<Vec<u32>> {
    cues.depth
        .as_ref()
        .map(|d| d.values.iter().map(|v| v.to_bits()).collect())
}

#[test]
fn defaults_are_calibrated_on_clean_frames() {
    // Depth: two seeds over the 30 clean frames (the warp drifts slowly, so one seed's 30
    // frames see few independent warps). Landmarks: the same frames ten times over (cheap with
    // depth off), frame indices continuing so that the states keep evolving.
    let mut depth_only = PerturbedCueParams::default();
    depth_only.landmarks.enabled = false;
    let absrel: Vec<f64> = [1, 2]
        .iter()
        .map(|&seed| {
            measure(&depth_only, seed, 1)
                .depth_absrel()
                .expect("clean frames with depth")
        })
        .collect();
    let mean_absrel = absrel.iter().sum::<f64>() / absrel.len() as f64;
    let mut landmarks_only = PerturbedCueParams::default();
    landmarks_only.depth.enabled = false;
    let q = measure(&landmarks_only, 3, 10);
    let f1 = q.landmark_f1().expect("visible landmarks");
    eprintln!(
        "defaults on {} clean frames: AbsRel {absrel:?} (mean {mean_absrel:.4}), landmark F1 \
         {f1:.4} (precision {:.4}, recall {:.4}, {:?})",
        fixture().frames.len(),
        q.landmark_precision().unwrap_or(f64::NAN),
        q.landmark_recall().unwrap_or(f64::NAN),
        q.landmark_counts()
    );
    assert!((0.06..=0.10).contains(&mean_absrel), "AbsRel {absrel:?}");
    assert!((0.85..=0.95).contains(&f1), "F1 {f1}");
    assert_eq!(q.clean_frames(), q.frames());
}

#[test]
fn same_seed_same_cues_and_different_seeds_differ() {
    let fx = fixture();
    let mut p = PerturbedCueParams::default();
    p.depth.width = 64;
    p.depth.height = 64;
    let run = |seed: u64| {
        let mut s = PerturbedCues::new(&p, FRAME_PX, FRAME_PX, seed)
            .expect("valid")
            .with_tree(&fx.tree);
        fx.frames[..8]
            .iter()
            .enumerate()
            .map(|(k, f)| s.cues(&input(k, Some(truth(f)))).expect("cues"))
            .collect::<Vec<_>>()
    };
    let (a, b, c) = (run(9), run(9), run(10));
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(depth_bits(x), depth_bits(y));
        assert_eq!(x.landmarks, y.landmarks);
    }
    assert!(
        a.iter()
            .zip(&c)
            .all(|(x, y)| depth_bits(x) != depth_bits(y))
    );
    assert!(a.iter().zip(&c).any(|(x, y)| x.landmarks != y.landmarks));
}

#[test]
fn exact_cues_fit_perfectly_and_disparity_falls_with_depth() {
    let fx = fixture();
    let frame = &fx.frames[10];
    for output in [DepthOutput::Depth, DepthOutput::Disparity] {
        let mut p = exact();
        p.depth.output = output;
        p.depth.width = FRAME_PX;
        p.depth.height = FRAME_PX;
        let mut s = PerturbedCues::new(&p, FRAME_PX, FRAME_PX, 1).expect("valid");
        let cues = s.cues(&input(0, Some(truth(frame)))).expect("cues");
        let d = cues.depth.expect("depth");
        let absrel = absrel_after_fit(&d, &frame.depth_mm, FRAME_PX, FRAME_PX).expect("fit");
        assert!(absrel < 1e-4, "{output:?}: AbsRel {absrel}");
        // At the frame's own size with no perturbation, each value is a monotone map of the
        // true depth: increasing for depth, decreasing for disparity.
        let mut pairs: Vec<(f32, f32)> = frame
            .depth_mm
            .iter()
            .zip(&d.values)
            .filter(|(z, _)| **z > 0.0)
            .map(|(z, v)| (*z, *v))
            .collect();
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        let (near, far) = (pairs[0], pairs[pairs.len() - 1]);
        assert!(far.0 > 2.0 * near.0, "{near:?} {far:?}");
        for w in pairs.windows(2) {
            if w[1].0 > w[0].0 * 1.0001 {
                match output {
                    DepthOutput::Depth => assert!(w[1].1 >= w[0].1, "{w:?}"),
                    DepthOutput::Disparity => assert!(w[1].1 <= w[0].1, "{w:?}"),
                }
            }
        }
        assert_eq!(
            d.kind,
            match output {
                DepthOutput::Depth => DepthKind::Relative,
                DepthOutput::Disparity => DepthKind::Disparity,
            }
        );
    }
    // The default disparity cue is about as good as the default depth cue.
    let mut p = PerturbedCueParams::default();
    p.depth.output = DepthOutput::Disparity;
    p.landmarks.enabled = false;
    let absrel = measure(&p, 1, 1).depth_absrel().expect("depth");
    assert!((0.04..=0.14).contains(&absrel), "disparity AbsRel {absrel}");
}

#[test]
fn absrel_after_fit_matches_hand_computed_values() {
    let depth_mm = [10.0f32, 20.0, 40.0, 0.0];
    let cue = |values: Vec<f32>, kind| DepthCue {
        width: 2,
        height: 2,
        values,
        kind,
    };
    // Affine in depth, and in inverse depth: perfect fits (the no-hit pixel is ignored).
    let rel = cue(vec![37.0, 67.0, 127.0, 5.0], DepthKind::Relative);
    assert!(absrel_after_fit(&rel, &depth_mm, 2, 2).expect("fit") < 1e-9);
    let disp = cue(vec![0.7, 0.6, 0.55, 9.0], DepthKind::Disparity);
    assert!(absrel_after_fit(&disp, &depth_mm, 2, 2).expect("fit") < 1e-6);
    // A constant cue fits the mean, 70/3: errors (13.33/10 + 3.33/20 + 16.67/40) / 3.
    let flat = cue(vec![1.0, 1.0, 1.0, 1.0], DepthKind::Relative);
    let expected =
        ((70.0 / 3.0 - 10.0) / 10.0 + (70.0 / 3.0 - 20.0) / 20.0 + (40.0 - 70.0 / 3.0) / 40.0)
            / 3.0;
    let got = absrel_after_fit(&flat, &depth_mm, 2, 2).expect("fit");
    assert!((got - expected).abs() < 1e-9, "{got} vs {expected}");
    // Holes are skipped; too few pixels or a size mismatch give None.
    let holes = cue(vec![f32::NAN, 67.0, 127.0, 5.0], DepthKind::Relative);
    assert!(absrel_after_fit(&holes, &depth_mm, 2, 2).expect("fit") < 1e-9);
    let one = cue(vec![f32::NAN, f32::NAN, 1.0, 1.0], DepthKind::Relative);
    assert_eq!(absrel_after_fit(&one, &depth_mm, 2, 2), None);
    assert_eq!(absrel_after_fit(&rel, &depth_mm[..3], 2, 2), None);
}

#[test]
fn landmark_counts_follow_the_documented_matching() {
    let w = 100;
    let truth = labels(vec![
        label("A", true, 50.0, 50.0),
        label("B", true, 20.0, 20.0),
        label("C", false, 0.0, 0.0),
        label("D", true, 80.0, 80.0),
    ]);
    let det = |branch: &str, score: f32, u: f32, v: f32| LandmarkDetection {
        branch: branch.to_owned(),
        score,
        u,
        v,
    };
    let detections = [
        det("A", 0.9, 56.0, 58.0),  // 10 px away: on the radius, a true positive
        det("B", 0.9, 40.0, 20.0),  // 20 px away: false positive, and B a false negative
        det("C", 0.6, 10.0, 10.0),  // invisible: false positive
        det("D", 0.49, 80.0, 80.0), // below the threshold: not a positive, D a false negative
    ];
    let c = landmark_counts(&detections, &truth, w);
    assert_eq!(
        c,
        LandmarkCounts {
            true_positives: 1,
            false_positives: 2,
            false_negatives: 2
        }
    );
    assert_eq!(c.precision(), Some(1.0 / 3.0));
    assert_eq!(c.recall(), Some(1.0 / 3.0));
    assert_eq!(c.f1(), Some(2.0 / 6.0));
    assert_eq!(LandmarkCounts::default().f1(), None);
}

/// A synthetic frame: constant depth, two sibling landmarks far apart, always visible.
struct Siblings {
    depth_mm: Vec<f32>,
    labels: FrameLabels,
}

const SYN_PX: u32 = 32;

impl Siblings {
    fn new(depth_mm: f32) -> Self {
        Self {
            depth_mm: vec![depth_mm; (SYN_PX * SYN_PX) as usize],
            labels: labels(vec![
                label("A", true, 6.0, 16.0),
                label("B", true, 26.0, 16.0),
                label("C", false, 0.0, 0.0),
            ]),
        }
    }

    fn truth(&self, degraded: bool) -> CueTruth<'_> {
        CueTruth {
            depth_mm: &self.depth_mm,
            labels: &self.labels,
            artifact_mask: &[],
            blur_px: 0.0,
            degraded,
        }
    }
}

fn landmarks_only() -> PerturbedCueParams {
    let mut p = PerturbedCueParams::default();
    p.depth.enabled = false;
    p
}

#[test]
fn identity_swaps_persist_and_start_near_the_default_rate() {
    let frame = Siblings::new(20.0);
    let p = landmarks_only();
    let mut s = PerturbedCues::new(&p, SYN_PX, SYN_PX, 5)
        .expect("valid")
        .with_siblings(vec![("B".into(), "A".into()), ("A".into(), "A".into())]);
    assert_eq!(s.siblings(), [("A".to_owned(), "B".to_owned())]);
    let frames = 6000;
    let mut eligible = 0usize;
    let mut swapped_run = 0usize;
    let mut runs: Vec<usize> = Vec::new();
    for k in 0..frames {
        if s.active_swap().is_none() {
            eligible += 1;
        }
        let cues = s.cues(&input(k, Some(frame.truth(false)))).expect("cues");
        // A detection named "A" nearer B's true position than A's shows the swap.
        let a = cues
            .landmarks
            .iter()
            .find(|d| d.branch == "A")
            .expect("A is always reported (visible)");
        let swapped = (a.u - 26.0).abs() < (a.u - 6.0).abs();
        if swapped {
            swapped_run += 1;
        } else if swapped_run > 0 {
            runs.push(swapped_run);
            swapped_run = 0;
        }
    }
    let rate = s.swap_onsets() as f64 / eligible as f64;
    let mean_run = runs.iter().sum::<usize>() as f64 / runs.len().max(1) as f64;
    // Binomial standard error at 2 % over ~5000 eligible frames is 0.002: ±0.006 is 3σ.
    assert!(
        (rate - p.landmarks.swap_onset).abs() < 0.006,
        "onset rate {rate}"
    );
    // Episodes follow each other directly at times, so observed runs are at least as long
    // as the mean episode (6 frames) on average.
    assert!(
        mean_run >= 4.0,
        "mean swapped run {mean_run} frames, {runs:?}"
    );
    assert!(runs.iter().any(|&r| r >= 10), "{runs:?}");
    // Without siblings there are no swaps.
    let mut lone = PerturbedCues::new(&p, SYN_PX, SYN_PX, 5).expect("valid");
    for k in 0..500 {
        let cues = lone
            .cues(&input(k, Some(frame.truth(false))))
            .expect("cues");
        let a = cues.landmarks.iter().find(|d| d.branch == "A").expect("A");
        assert!((a.u - 6.0).abs() < (a.u - 26.0).abs());
    }
    assert_eq!(lone.swap_onsets(), 0);
}

#[test]
fn misses_grow_with_distance_and_degraded_frames_collapse() {
    let p = landmarks_only();
    let positives = |depth_mm: f32, degraded: bool| {
        let frame = Siblings::new(depth_mm);
        let mut s = PerturbedCues::new(&p, SYN_PX, SYN_PX, 11).expect("valid");
        let mut hits = 0usize;
        for k in 0..1000 {
            let cues = s
                .cues(&input(k, Some(frame.truth(degraded))))
                .expect("cues");
            hits += cues
                .landmarks
                .iter()
                .filter(|d| d.branch != "C" && d.score >= LANDMARK_SCORE_THRESHOLD)
                .count();
        }
        hits as f64 / 2000.0
    };
    let near = positives(20.0, false);
    let mid = positives(p.landmarks.miss_distance_mm as f32, false);
    let far = positives(250.0, false);
    assert!(near > 0.9, "near detection rate {near}");
    assert!(
        (0.3..0.7).contains(&mid),
        "detection rate at miss_distance_mm {mid}"
    );
    assert!(far < 0.05, "far detection rate {far}");
    let degraded = positives(20.0, true);
    assert!(degraded < 0.05, "degraded detection rate {degraded}");

    // False alarms name the invisible landmark C: on clear frames at the false-alarm rate, on
    // degraded ones as confident garbage at the degraded rate (one candidate, so the share of
    // frames is 1 − e^(−rate)).
    let garbage = |degraded: bool| {
        let frame = Siblings::new(20.0);
        let mut s = PerturbedCues::new(&p, SYN_PX, SYN_PX, 12).expect("valid");
        (0..2000)
            .filter(|&k| {
                s.cues(&input(k, Some(frame.truth(degraded))))
                    .expect("cues")
                    .landmarks
                    .iter()
                    .any(|d| d.branch == "C" && d.score >= LANDMARK_SCORE_THRESHOLD)
            })
            .count() as f64
            / 2000.0
    };
    let expected_clear = 1.0 - (-p.landmarks.false_alarm_rate).exp();
    let expected_degraded = 1.0 - (-p.landmarks.degraded_false_alarm_rate).exp();
    let (clear, degraded) = (garbage(false), garbage(true));
    assert!(
        (clear - expected_clear).abs() < 0.02,
        "{clear} vs {expected_clear}"
    );
    assert!(
        (degraded - expected_degraded).abs() < 0.03,
        "{degraded} vs {expected_degraded}"
    );

    // On the airway: degraded frames lose almost all true positives, and positions wander.
    let fx = fixture();
    let mut s = PerturbedCues::new(&p, FRAME_PX, FRAME_PX, 2)
        .expect("valid")
        .with_tree(&fx.tree);
    let mut q = CueQuality::new();
    for (k, f) in fx.frames.iter().enumerate() {
        let t = CueTruth {
            degraded: true,
            ..truth(f)
        };
        let cues = s.cues(&input(k, Some(t))).expect("cues");
        q.add_frame(&cues, &t, FRAME_PX, FRAME_PX);
    }
    assert_eq!(q.clean_frames(), 0);
    let recall = q.landmark_counts_all().recall().expect("visible landmarks");
    assert!(recall < 0.1, "degraded recall {recall}");
}

#[test]
fn occluding_masks_collapse_detections_and_give_wrong_depth() {
    let frame = Siblings::new(30.0);
    let n = (SYN_PX * SYN_PX) as usize;
    let bubbles = ArtifactKind::Bubbles.mask_bit();
    // Bubbles over the left half (where A is).
    let mask: Vec<u16> = (0..n)
        .map(|k| {
            if k % SYN_PX as usize <= 12 {
                bubbles
            } else {
                0
            }
        })
        .collect();
    let mut p = exact();
    p.depth.width = SYN_PX;
    p.depth.height = SYN_PX;
    let mut s = PerturbedCues::new(&p, SYN_PX, SYN_PX, 3).expect("valid");
    let t = CueTruth {
        artifact_mask: &mask,
        ..frame.truth(false)
    };
    let cues = s.cues(&input(0, Some(t))).expect("cues");
    let d = cues.depth.expect("depth");
    // With no other perturbation, value = z / mean(z): bubbles read as a near surface at
    // bubble_depth_frac × the median depth, the rest as the true depth.
    let inside = d.values[16 * SYN_PX as usize + 2];
    let outside = d.values[16 * SYN_PX as usize + 28];
    assert!((outside - 1.0).abs() < 1e-5, "{outside}");
    assert!(
        (inside - p.depth.bubble_depth_frac as f32).abs() < 1e-5,
        "{inside}"
    );
    // A under the bubbles collapses; B (clear) does not; 40 % coverage exceeds the default
    // 30 % collapse coverage, so every score falls.
    let a = cues.landmarks.iter().find(|d| d.branch == "A").expect("A");
    assert!(a.score < LANDMARK_SCORE_THRESHOLD, "{a:?}");
    assert!(!is_clean(&t));
    // Sensor noise and compression are in every real video: such frames stay clean.
    let grain = vec![ArtifactKind::Noise.mask_bit() | ArtifactKind::Compression.mask_bit(); n];
    let t_grain = CueTruth {
        artifact_mask: &grain,
        ..frame.truth(false)
    };
    assert!(is_clean(&t_grain));

    // Red-out: the whole frame reads as a flat near wall.
    let red = vec![ArtifactKind::RedOut.mask_bit(); n];
    let t = CueTruth {
        artifact_mask: &red,
        ..frame.truth(false)
    };
    let d = s
        .cues(&input(1, Some(t)))
        .expect("cues")
        .depth
        .expect("depth");
    assert!(
        d.values
            .iter()
            .all(|v| (v - p.depth.red_out_depth_frac as f32).abs() < 1e-5)
    );
}

#[test]
fn holes_are_non_finite_and_cover_the_requested_share() {
    let fx = fixture();
    for hole_fraction in [0.0, 0.05] {
        let mut p = PerturbedCueParams::default();
        p.landmarks.enabled = false;
        p.depth.hole_fraction = hole_fraction;
        let mut s = PerturbedCues::new(&p, FRAME_PX, FRAME_PX, 4).expect("valid");
        let mut holes = 0usize;
        let mut total = 0usize;
        for (k, f) in fx.frames[..5].iter().enumerate() {
            let d = s
                .cues(&input(k, Some(truth(f))))
                .expect("cues")
                .depth
                .expect("depth");
            holes += d.values.iter().filter(|v| !v.is_finite()).count();
            assert!(d.values.iter().all(|v| v.is_finite() || v.is_nan()));
            total += d.values.len();
        }
        let share = holes as f64 / total as f64;
        if hole_fraction == 0.0 {
            assert_eq!(holes, 0);
        } else {
            // Overlapping discs cover a little less than their summed area.
            assert!((0.035..=0.055).contains(&share), "hole share {share}");
        }
    }
}

#[test]
fn bad_truth_gives_errors_or_empty_cues_never_a_panic() {
    let frame = Siblings::new(20.0);
    let p = PerturbedCueParams::default();
    let mut s = PerturbedCues::new(&p, SYN_PX, SYN_PX, 1).expect("valid");
    assert_eq!(s.name(), "perturbed");
    assert!(matches!(
        s.cues(&input(0, None)),
        Err(CueError::NeedsTruth { .. })
    ));
    let empty = CueTruth {
        depth_mm: &[],
        ..frame.truth(false)
    };
    assert!(matches!(
        s.cues(&input(0, Some(empty))),
        Err(CueError::BadInput { .. })
    ));
    let short_mask = [0u16; 3];
    let bad_mask = CueTruth {
        artifact_mask: &short_mask,
        ..frame.truth(false)
    };
    assert!(matches!(
        s.cues(&input(0, Some(bad_mask))),
        Err(CueError::BadInput { .. })
    ));
    // All-NaN depth: no depth cue; landmarks at NaN positions are not reported.
    let nan_depth = vec![f32::NAN; (SYN_PX * SYN_PX) as usize];
    let nan_labels = labels(vec![
        label("A", true, f32::NAN, 3.0),
        label("B", true, 5.0, 5.0),
    ]);
    let t = CueTruth {
        depth_mm: &nan_depth,
        labels: &nan_labels,
        artifact_mask: &[],
        blur_px: f32::NAN,
        degraded: false,
    };
    let cues = s.cues(&input(1, Some(t))).expect("cues");
    assert!(cues.depth.is_none());
    assert!(cues.landmarks.iter().all(|d| d.branch != "A"));
    assert!(
        cues.landmarks
            .iter()
            .all(|d| d.u.is_finite() && d.v.is_finite() && d.score.is_finite())
    );
    let mut q = CueQuality::new();
    q.add_frame(&cues, &t, SYN_PX, SYN_PX);
    assert_eq!(q.depth_absrel_all(), None);
}

/// Makes one field of the parameters invalid.
type Spoil = fn(&mut PerturbedCueParams);

#[test]
fn params_validation_names_field_value_and_range() {
    assert!(PerturbedCueParams::default().validate().is_ok());
    let cases: Vec<(&str, Spoil)> = vec![
        ("depth.width", |p| p.depth.width = 0),
        ("depth.height", |p| p.depth.height = 5000),
        ("depth.scale_drift", |p| p.depth.scale_drift = -0.1),
        ("depth.shift_drift", |p| p.depth.shift_drift = f64::NAN),
        ("depth.drift_frames", |p| p.depth.drift_frames = 0.5),
        ("depth.warp_amplitude", |p| p.depth.warp_amplitude = 2.0),
        ("depth.blur_px", |p| p.depth.blur_px = 51.0),
        ("depth.noise", |p| p.depth.noise = f64::INFINITY),
        ("depth.hole_fraction", |p| p.depth.hole_fraction = 0.6),
        ("depth.hole_radius_px", |p| p.depth.hole_radius_px = 0.1),
        ("depth.bubble_depth_frac", |p| {
            p.depth.bubble_depth_frac = 0.0
        }),
        ("depth.specular_depth_frac", |p| {
            p.depth.specular_depth_frac = 1.5
        }),
        ("depth.mucus_smear_px", |p| p.depth.mucus_smear_px = -1.0),
        ("depth.red_out_depth_frac", |p| {
            p.depth.red_out_depth_frac = 0.0
        }),
        ("depth.degraded_gain", |p| p.depth.degraded_gain = 0.5),
        ("depth.motion_blur_gain", |p| p.depth.motion_blur_gain = 3.0),
        ("landmarks.miss_base", |p| p.landmarks.miss_base = 1.5),
        ("landmarks.miss_distance_mm", |p| {
            p.landmarks.miss_distance_mm = 0.0
        }),
        ("landmarks.miss_distance_softness_mm", |p| {
            p.landmarks.miss_distance_softness_mm = 0.0
        }),
        ("landmarks.min_apparent_frac", |p| {
            p.landmarks.min_apparent_frac = -0.1
        }),
        ("landmarks.apparent_softness_frac", |p| {
            p.landmarks.apparent_softness_frac = 0.0
        }),
        ("landmarks.correlation_frames", |p| {
            p.landmarks.correlation_frames = 0.0
        }),
        ("landmarks.false_alarm_rate", |p| {
            p.landmarks.false_alarm_rate = 21.0
        }),
        ("landmarks.position_noise_frac", |p| {
            p.landmarks.position_noise_frac = -0.01
        }),
        ("landmarks.swap_onset", |p| p.landmarks.swap_onset = 1.1),
        ("landmarks.swap_mean_frames", |p| {
            p.landmarks.swap_mean_frames = 0.0
        }),
        ("landmarks.degraded_collapse", |p| {
            p.landmarks.degraded_collapse = 2.0
        }),
        ("landmarks.collapse_coverage", |p| {
            p.landmarks.collapse_coverage = 0.0
        }),
        ("landmarks.degraded_position_gain", |p| {
            p.landmarks.degraded_position_gain = 0.0
        }),
        ("landmarks.degraded_false_alarm_rate", |p| {
            p.landmarks.degraded_false_alarm_rate = -1.0
        }),
    ];
    for (field, spoil) in cases {
        let mut p = PerturbedCueParams::default();
        spoil(&mut p);
        let err = p.validate().expect_err(field);
        let CueParamError::Invalid {
            field: f, allowed, ..
        } = &err;
        assert_eq!(f, field);
        assert!(allowed.contains("..="), "{err}");
        assert!(err.to_string().contains(field), "{err}");
        assert!(PerturbedCues::new(&p, 8, 8, 1).is_err());
    }
    assert!(PerturbedCues::new(&PerturbedCueParams::default(), 0, 8, 1).is_err());

    // serde: every field defaulted, unknown fields refused.
    let empty: PerturbedCueParams = serde_json::from_str("{}").expect("all defaulted");
    assert_eq!(empty, PerturbedCueParams::default());
    let partial: PerturbedCueParams =
        serde_json::from_str(r#"{"depth": {"output": "disparity", "noise": 0.1}}"#)
            .expect("partial");
    assert_eq!(partial.depth.output, DepthOutput::Disparity);
    assert_eq!(partial.depth.noise, 0.1);
    assert_eq!(partial.landmarks, LandmarkNoiseParams::default());
    assert!(serde_json::from_str::<PerturbedCueParams>(r#"{"depth": {"nosie": 0.1}}"#).is_err());
    assert!(serde_json::from_str::<PerturbedCueParams>(r#"{"extra": 1}"#).is_err());
    let round: PerturbedCueParams =
        serde_json::from_str(&serde_json::to_string(&partial).expect("ser")).expect("de");
    assert_eq!(round, partial);
}

#[test]
fn sibling_pairs_share_the_named_parent() {
    let pairs = sibling_pairs(&fixture().tree);
    let has = |a: &str, b: &str| pairs.contains(&(a.to_owned(), b.to_owned()));
    assert!(has("LMB", "RMB"), "{pairs:?}");
    assert!(has("RIB", "RUL"), "{pairs:?}");
    assert!(!has("RMB", "RUL"), "parent and child are not siblings");
    assert!(pairs.iter().all(|(a, b)| a < b));
}

#[test]
fn quality_summary_serialises_the_calibration_figures() {
    let q = measure(&landmarks_only(), 8, 1);
    let s = q.summary();
    assert_eq!(s.frames, fixture().frames.len());
    assert_eq!(s.landmark_f1, q.landmark_f1());
    assert_eq!(s.depth_absrel, None);
    let json = serde_json::to_string(&s).expect("serialises");
    assert!(json.contains("\"landmark_f1\":0.") && json.contains("\"depth_absrel\":null"));
}

/// Variance of `values` over the pixels where `take` holds.
fn variance(values: &[f32], take: impl Fn(usize) -> bool) -> f64 {
    let picked: Vec<f64> = values
        .iter()
        .enumerate()
        .filter(|(k, v)| take(*k) && v.is_finite())
        .map(|(_, v)| f64::from(*v))
        .collect();
    let mean = picked.iter().sum::<f64>() / picked.len() as f64;
    picked.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / picked.len() as f64
}

#[test]
fn mucus_smears_specular_reads_near_and_motion_blur_smooths() {
    let fx = fixture();
    let frame = &fx.frames[12];
    let w = FRAME_PX as usize;
    let n = frame.depth_mm.len();
    let mut p = exact();
    p.depth.width = FRAME_PX;
    p.depth.height = FRAME_PX;
    let run = |mask: &[u16], blur_px: f32| {
        let mut s = PerturbedCues::new(&p, FRAME_PX, FRAME_PX, 6).expect("valid");
        let t = CueTruth {
            artifact_mask: mask,
            blur_px,
            ..truth(frame)
        };
        s.cues(&input(0, Some(t)))
            .expect("cues")
            .depth
            .expect("depth")
            .values
    };
    let clean = run(&[], 0.0);
    // Mucus over the central third: the depth there is smeared (much less variance than the
    // true depth), the rest untouched.
    let central =
        |k: usize| (w / 3..2 * w / 3).contains(&(k % w)) && (w / 3..2 * w / 3).contains(&(k / w));
    let mucus: Vec<u16> = (0..n)
        .map(|k| {
            if central(k) {
                ArtifactKind::Mucus.mask_bit()
            } else {
                0
            }
        })
        .collect();
    let smeared = run(&mucus, 0.0);
    let (v_clean, v_mucus) = (variance(&clean, central), variance(&smeared, central));
    assert!(v_mucus < 0.5 * v_clean, "variance {v_mucus} vs {v_clean}");
    assert!(
        (0..n)
            .filter(|&k| !central(k))
            .all(|k| smeared[k] == clean[k])
    );
    // Specular highlights read nearer than the wall they sit on.
    let specular: Vec<u16> = (0..n)
        .map(|k| {
            if central(k) {
                ArtifactKind::Specular.mask_bit()
            } else {
                0
            }
        })
        .collect();
    let highlight = run(&specular, 0.0);
    assert!(
        (0..n)
            .filter(|&k| central(k))
            .all(|k| highlight[k] < clean[k])
    );
    // Motion blur smooths the map: neighbouring values differ less (squared differences).
    let roughness =
        |v: &[f32]| -> f64 { v.windows(2).map(|p| f64::from(p[1] - p[0]).powi(2)).sum() };
    let blurred = run(&[], 8.0);
    assert!(roughness(&blurred) < 0.8 * roughness(&clean));
}

#[test]
fn degraded_frames_give_worse_depth_than_clean_ones() {
    let fx = fixture();
    let mut p = PerturbedCueParams::default();
    p.landmarks.enabled = false;
    p.depth.width = 128;
    p.depth.height = 128;
    let mut s = PerturbedCues::new(&p, FRAME_PX, FRAME_PX, 7).expect("valid");
    let mut q = CueQuality::new();
    for (k, f) in fx.frames.iter().enumerate() {
        let t = CueTruth {
            degraded: k % 2 == 1,
            ..truth(f)
        };
        let cues = s.cues(&input(k, Some(t))).expect("cues");
        q.add_frame(&cues, &t, FRAME_PX, FRAME_PX);
    }
    assert_eq!(q.clean_frames(), fx.frames.len() / 2);
    let clean = q.depth_absrel().expect("clean depth");
    let all = q.depth_absrel_all().expect("depth");
    assert!(all > 1.5 * clean, "all {all} vs clean {clean}");
}
