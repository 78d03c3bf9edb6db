//! Tracking time per frame (cue generation excluded) at 256×256 with perfect cues, on one
//! thread, with SR-5 and cost evaluations per frame from the same run (issue 5, item 9; target:
//! a median of 20 ms or less per frame on one core).
//!
//! The airway is `grow(adult, seed 7)` meshed with the default `MeshParams`; the flight is 60
//! frames up to 1.2 mm apart from 30 mm above the carina (closer when the path is short) along trachea → RMB → RIB, looking 8 mm
//! ahead, swaying off the axis and slowly rolling. Perfect cues: the true depth at the true pose
//! (relative, holes where nothing is hit) and the true visible landmarks as detections of score
//! 1. The tracker is single-threaded (it never calls rayon), so one process thread is one core.
//!
//! Before criterion's wall-clock figure for a whole flight, the bench prints per-frame figures
//! of one pass for several cost grids: median and p95 of the wall time and of the thread's
//! on-CPU time (`/proc/thread-self/schedstat`, which a shared, overloaded machine inflates far
//! less than wall time), mean evaluations per frame, and SR-5.
//!
//! Run: `cargo bench -p bronchosim-tracker --bench track` (`TRACK_DEFAULTS_ONLY=1` skips the sweep).

use std::hint::black_box;
use std::time::Instant;

use bronchosim::airway::Airway;
use bronchosim::anatomy::{TreeParams, grow};
use bronchosim::camera::Camera;
use bronchosim::mesh::{MeshParams, build};
use bronchosim::pose::Pose;
use bronchosim::render::DepthRenderer;
use bronchosim_tracker::cues::{Cues, DepthCue, DepthKind, LandmarkDetection};
use bronchosim_tracker::metrics::pose_error;
use bronchosim_tracker::{Tracker, TrackerMap, TrackerParams};
use criterion::{Criterion, criterion_group, criterion_main};
use glam::Vec3;

const FRAMES: usize = 60;
const STEP_MM: f32 = 1.2;

/// The trachea → RMB → RIB centerline as one polyline (unnamed trunks between names included).
fn path(airway: &Airway) -> Vec<Vec3> {
    let tree = airway.tree();
    let mut points: Vec<Vec3> = Vec::new();
    for name in ["Trachea", "RMB", "RIB"] {
        let mut id = tree.branch_by_name(name).expect("named branch").id;
        let mut chain = vec![id];
        while let Some(parent) = tree.branch(id).and_then(|b| b.parent) {
            if tree
                .branch(parent)
                .and_then(|b| b.name.as_deref())
                .is_some()
            {
                break;
            }
            chain.push(parent);
            id = parent;
        }
        for id in chain.into_iter().rev() {
            for p in &tree.branch(id).expect("branch").points_mm {
                if points.last().is_none_or(|q| q.distance(*p) > 1e-4) {
                    points.push(*p);
                }
            }
        }
    }
    points
}

fn at_arc(points: &[Vec3], s_mm: f32) -> Vec3 {
    let mut left = s_mm.max(0.0);
    for w in points.windows(2) {
        let len = w[0].distance(w[1]);
        if left <= len && len > 0.0 {
            return w[0].lerp(w[1], left / len);
        }
        left -= len;
    }
    *points.last().expect("non-empty path")
}

/// The same flight as the unit tests' (`testkit::flight`), longer.
fn flight(airway: &Airway) -> Vec<Pose> {
    let points = path(airway);
    let trachea = airway.tree().branch_by_name("Trachea").expect("trachea");
    let start = trachea.length_mm() - 30.0;
    let total: f32 = points.windows(2).map(|w| w[0].distance(w[1])).sum();
    // End 10 mm before the path does, so the look-ahead point stays on it.
    let step_mm = STEP_MM.min((total - start - 10.0) / (FRAMES - 1) as f32);
    (0..FRAMES)
        .map(|k| {
            let s = start + step_mm * k as f32;
            let eye = at_arc(&points, s);
            let forward = (at_arc(&points, s + 8.0) - eye).normalize_or_zero();
            let side = forward.cross(Vec3::Y).normalize_or_zero();
            let radius = airway.nearest_centerline(eye).map_or(1.0, |h| h.radius_mm);
            let eye = eye + side * (0.15 * radius * (k as f32 * 0.2).sin());
            let base = Pose::looking(eye, forward, Vec3::Y).expect("valid pose");
            let roll = glam::Quat::from_rotation_z(0.3 + 0.01 * k as f32);
            Pose::new(base.rotation * roll, eye)
        })
        .collect()
}

fn perfect_cues(map: &TrackerMap, camera: &Camera, pose: &Pose) -> Cues {
    let renderer = DepthRenderer::new(camera).expect("valid camera");
    let mut depth = vec![0.0f32; renderer.pixel_count()];
    renderer
        .render(map.scene(), pose, &mut depth, None)
        .expect("buffer size");
    let labels = map.landmarks().labels(camera, &map.scene().bvh, pose);
    Cues {
        depth: Some(DepthCue {
            width: camera.width,
            height: camera.height,
            values: depth
                .iter()
                .map(|&z| if z > 0.0 { z } else { f32::NAN })
                .collect(),
            kind: DepthKind::Relative,
        }),
        landmarks: labels
            .into_iter()
            .filter(|l| l.visible)
            .map(|l| LandmarkDetection {
                branch: l.branch,
                score: 1.0,
                u: l.u,
                v: l.v,
            })
            .collect(),
    }
}

fn thread_cpu_ns() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    text.split_whitespace().next()?.parse().ok()
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i]
}

/// One pass over the flight: per-frame figures.
fn summary(
    label: &str,
    map: &TrackerMap,
    camera: &Camera,
    params: &TrackerParams,
    poses: &[Pose],
    cues: &[Cues],
) {
    let mut tracker = Tracker::new(map, camera, params, poses[0]).expect("tracker");
    let (mut wall_ms, mut cpu_ms) = (Vec::new(), Vec::new());
    let (mut evaluations, mut within_5, mut failed, mut reinit) = (0usize, 0usize, 0usize, 0usize);
    let mut worst_mm: f64 = 0.0;
    for (truth, c) in poses.iter().zip(cues) {
        let cpu0 = thread_cpu_ns();
        let wall0 = Instant::now();
        let est = tracker.track(Some(black_box(c)));
        wall_ms.push(wall0.elapsed().as_secs_f64() * 1e3);
        if let (Some(a), Some(b)) = (cpu0, thread_cpu_ns()) {
            cpu_ms.push((b - a) as f64 * 1e-6);
        }
        evaluations += est.evaluations;
        failed += usize::from(est.failed);
        reinit += usize::from(est.reinit);
        let (error_mm, _) = pose_error(truth, &est.world_from_camera);
        within_5 += usize::from(error_mm < 5.0);
        worst_mm = worst_mm.max(error_mm);
    }
    wall_ms.sort_by(f64::total_cmp);
    cpu_ms.sort_by(f64::total_cmp);
    let n = poses.len();
    let cpu = if cpu_ms.is_empty() {
        "on-CPU n/a".to_owned()
    } else {
        format!(
            "on-CPU median {:.2} ms p95 {:.2} ms",
            percentile(&cpu_ms, 0.5),
            percentile(&cpu_ms, 0.95)
        )
    };
    eprintln!(
        "{label}: wall median {:.2} ms p95 {:.2} ms; {cpu}; {:.1} evaluations/frame; SR-5 {:.3} (worst {worst_mm:.2} mm); {failed} failed, {reinit} re-initialised, {n} frames",
        percentile(&wall_ms, 0.5),
        percentile(&wall_ms, 0.95),
        evaluations as f64 / n as f64,
        within_5 as f64 / n as f64,
    );
}

fn bench(c: &mut Criterion) {
    let tree = grow(&TreeParams::adult(), 7).expect("the adult preset grows");
    let mesh = build(&tree, &MeshParams::default()).expect("the grown tree meshes");
    let airway = Airway::new(tree, mesh).expect("grown airways are valid");
    let map = TrackerMap::new(&airway).expect("map");
    let camera = Camera::default_bronchoscope();
    let poses = flight(&airway);
    let cues: Vec<Cues> = poses
        .iter()
        .map(|p| perfect_cues(&map, &camera, p))
        .collect();
    let defaults = TrackerParams::default();
    // `TRACK_DEFAULTS_ONLY=1` skips the grid/budget sweep (a quicker check of the defaults).
    let sweep: &[(u32, usize)] = if std::env::var_os("TRACK_DEFAULTS_ONLY").is_some() {
        &[]
    } else {
        &[(12, 60), (16, 40), (16, 80), (24, 60), (32, 60)]
    };
    for &(w, budget) in sweep {
        let params = TrackerParams {
            cost_width: w,
            cost_height: w,
            max_evaluations: budget,
            ..defaults.clone()
        };
        summary(
            &format!("grid {w}x{w}, budget {budget}"),
            &map,
            &camera,
            &params,
            &poses,
            &cues,
        );
    }
    summary("defaults", &map, &camera, &defaults, &poses, &cues);

    let mut group = c.benchmark_group("track");
    group.sample_size(10);
    group.bench_function("flight_60_frames_256_defaults", |b| {
        b.iter(|| {
            let mut tracker = Tracker::new(&map, &camera, &defaults, poses[0]).expect("tracker");
            for c in &cues {
                black_box(tracker.track(Some(black_box(c))));
            }
        });
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
