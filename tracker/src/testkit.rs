//! Test fixtures shared by the tracker's unit tests: a grown adult airway meshed coarsely (built
//! once), a scripted flight along trachea → RMB → RIB, and perfect cues (true depth at the true
//! pose, true landmark labels as detections with score 1).

use std::sync::OnceLock;

use bronchosim::airway::Airway;
use bronchosim::anatomy::{TreeParams, grow};
use bronchosim::camera::Camera;
use bronchosim::mesh::{self, MeshParams};
use bronchosim::pose::Pose;
use bronchosim::render::DepthRenderer;
use glam::Vec3;

use crate::cues::{Cues, DepthCue, DepthKind, LandmarkDetection};
use crate::map::TrackerMap;

/// The seed of the test airway.
pub const SEED: u64 = 7;

/// A grown adult airway at a coarse voxel (fast in dev builds), built once.
pub fn airway() -> &'static Airway {
    static AIRWAY: OnceLock<Airway> = OnceLock::new();
    AIRWAY.get_or_init(|| {
        let tree = grow(&TreeParams::adult(), SEED).expect("adult preset grows");
        let params = MeshParams {
            voxel_mm: 0.9,
            ..MeshParams::default()
        };
        let mesh = mesh::build(&tree, &params).expect("meshes");
        Airway::new(tree, mesh).expect("consistent airway")
    })
}

/// The tracker map of [`airway`], built once.
pub fn map() -> &'static TrackerMap {
    static MAP: OnceLock<TrackerMap> = OnceLock::new();
    MAP.get_or_init(|| TrackerMap::new(airway()).expect("map builds"))
}

/// The centerline path trachea → RMB → RIB as one polyline.
fn path() -> Vec<Vec3> {
    let tree = airway().tree();
    let mut points: Vec<Vec3> = Vec::new();
    for name in ["Trachea", "RMB", "RIB"] {
        let mut id = tree.branch_by_name(name).expect("named branch").id;
        // The named branches may be joined by unnamed trunks: walk up to the previous name.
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

/// The point at arc length `s_mm` of a polyline (clamped to its ends).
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

/// `frames` poses along the path, `step_mm` apart, starting `start_back_mm` above the carina,
/// looking 8 mm ahead along the path, slightly off the axis and slowly rolling (so the test
/// is not a centred flight).
pub fn flight(frames: usize, step_mm: f32, start_back_mm: f32) -> Vec<Pose> {
    let points = path();
    let tree = airway().tree();
    let trachea = tree.branch_by_name("Trachea").expect("trachea");
    let start = trachea.length_mm() - start_back_mm;
    (0..frames)
        .map(|k| {
            let s = start + step_mm * k as f32;
            let eye = at_arc(&points, s);
            let ahead = at_arc(&points, s + 8.0);
            let forward = (ahead - eye).normalize_or_zero();
            let side = forward.cross(Vec3::Y).normalize_or_zero();
            let radius = airway()
                .nearest_centerline(eye)
                .map_or(1.0, |h| h.radius_mm);
            let eye = eye + side * (0.15 * radius * (k as f32 * 0.2).sin());
            crate::cost::facing(eye, forward, 0.3 + 0.01 * k as f32).expect("valid facing")
        })
        .collect()
}

/// Perfect cues for `pose` seen by `camera`: the true depth (relative, holes where nothing is
/// hit) and the true visible landmarks with score 1.
pub fn perfect_cues(camera: &Camera, pose: &Pose) -> Cues {
    let renderer = DepthRenderer::new(camera).expect("valid camera");
    let mut depth = vec![0.0f32; renderer.pixel_count()];
    renderer
        .render(map().scene(), pose, &mut depth, None)
        .expect("buffer size");
    let values = depth
        .iter()
        .map(|&z| if z > 0.0 { z } else { f32::NAN })
        .collect();
    let labels = map().landmarks().labels(camera, &map().scene().bvh, pose);
    Cues {
        depth: Some(DepthCue {
            width: camera.width,
            height: camera.height,
            values,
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
