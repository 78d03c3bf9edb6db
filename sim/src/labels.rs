//! Ground-truth labels of a pose: the paper's landmarks, visible branches, and where the camera is.
//!
//! PANSv2 defines one landmark per named branch: it is **visible** when any point of the branch's
//! centerline is visible from the camera — in view (in front of the lens, on the image, inside
//! the lens's valid region), not occluded by the wall, and within range (`near_mm`..`far_mm`) — and
//! its 2D position is the projection of the **furthest** visible centerline point. The tracker's
//! expected projections call the same [`LandmarkSet::project`], so the landmark cost is zero at
//! the true pose with perfect cues.
//!
//! "Any centerline point" is made concrete by resampling each centerline at
//! [`LandmarkSet::DEFAULT_SPACING_MM`] (the polyline's own vertices are kept), since the stored
//! polylines are sparse. Samples are tested furthest-first, so the first visible one answers both
//! questions and the test usually stops early.

use glam::{Vec2, Vec3};
use serde::{Deserialize, Serialize};

use crate::anatomy::{AirwayTree, BranchId};
use crate::camera::{Camera, Lens};
use crate::pose::Pose;
use crate::raycast::Bvh;

/// One landmark's label in one frame, as written to `labels.json` and `frames.jsonl`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LandmarkLabel {
    /// The named branch.
    pub branch: String,
    /// Whether any of its centerline points is visible.
    pub visible: bool,
    /// Pixel column of the furthest visible centerline point (OpenCV convention); 0 if invisible.
    pub u: f32,
    /// Pixel row of the furthest visible centerline point; 0 if invisible.
    pub v: f32,
}

/// Where a landmark projects from a pose, if it is visible.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Projection {
    /// Pixel coordinates of the furthest visible centerline point.
    pub uv: Vec2,
    /// Its distance from the camera centre, millimetres.
    pub distance_mm: f32,
}

/// A branch's centerline resampled for visibility tests.
#[derive(Clone, Debug, PartialEq)]
pub struct SampledLandmark {
    /// The branch it belongs to.
    pub branch: BranchId,
    /// Its anatomical name.
    pub name: String,
    /// Centerline samples, LPS world millimetres, proximal to distal.
    pub samples_mm: Vec<Vec3>,
    /// Centre of the samples' bounding sphere, for quick culling.
    center_mm: Vec3,
    /// Radius of that sphere, millimetres.
    radius_mm: f32,
}

/// The landmarks of an airway (one per named branch, id order), or every branch's centerline
/// when built with [`LandmarkSet::all_branches`].
#[derive(Clone, Debug, PartialEq)]
pub struct LandmarkSet {
    /// The landmarks, in branch-id order.
    pub landmarks: Vec<SampledLandmark>,
}

/// Resamples a polyline so that consecutive samples are at most `spacing_mm` apart, keeping its
/// vertices.
fn resample(points: &[Vec3], spacing_mm: f32) -> Vec<Vec3> {
    let mut out = Vec::with_capacity(points.len() * 4);
    if let Some(first) = points.first() {
        out.push(*first);
    }
    for w in points.windows(2) {
        let len = w[0].distance(w[1]);
        let steps = (len / spacing_mm).ceil().max(1.0) as usize;
        for k in 1..=steps {
            out.push(w[0].lerp(w[1], k as f32 / steps as f32));
        }
    }
    out
}

fn landmark(
    tree: &AirwayTree,
    id: BranchId,
    name: String,
    spacing_mm: f32,
) -> Option<SampledLandmark> {
    let branch = tree.branch(id)?;
    let samples_mm = resample(&branch.points_mm, spacing_mm);
    let (lo, hi) = samples_mm.iter().fold(
        (Vec3::splat(f32::MAX), Vec3::splat(f32::MIN)),
        |(lo, hi), p| (lo.min(*p), hi.max(*p)),
    );
    let center_mm = (lo + hi) * 0.5;
    let radius_mm = samples_mm
        .iter()
        .map(|p| p.distance(center_mm))
        .fold(0.0, f32::max);
    (!samples_mm.is_empty()).then_some(SampledLandmark {
        branch: id,
        name,
        samples_mm,
        center_mm,
        radius_mm,
    })
}

impl LandmarkSet {
    /// Default centerline sample spacing, millimetres: finer than the narrowest lumen seen.
    pub const DEFAULT_SPACING_MM: f32 = 1.0;

    /// One landmark per named branch, in id order.
    pub fn new(tree: &AirwayTree) -> Self {
        Self::with_spacing(tree, Self::DEFAULT_SPACING_MM)
    }

    /// Like [`LandmarkSet::new`] with another sample spacing (clamped to at least 0.05 mm).
    pub fn with_spacing(tree: &AirwayTree, spacing_mm: f32) -> Self {
        let spacing_mm = spacing_mm.max(0.05);
        let landmarks = tree
            .branches
            .iter()
            .filter_map(|b| landmark(tree, b.id, b.name.clone()?, spacing_mm))
            .collect();
        Self { landmarks }
    }

    /// Every branch's centerline, named or not (for the set of visible branches).
    pub fn all_branches(tree: &AirwayTree) -> Self {
        let landmarks = tree
            .branches
            .iter()
            .filter_map(|b| {
                let name = b.name.clone().unwrap_or_else(|| format!("#{}", b.id));
                landmark(tree, b.id, name, Self::DEFAULT_SPACING_MM)
            })
            .collect();
        Self { landmarks }
    }

    /// Projects every landmark from `pose` (see the module doc); `None` where invisible.
    /// Results are in the order of [`LandmarkSet::landmarks`].
    pub fn project(
        &self,
        camera: &Camera,
        lens: &Lens,
        bvh: &Bvh,
        pose: &Pose,
        out: &mut Vec<Option<Projection>>,
    ) {
        out.clear();
        let camera_from_world = pose.inverse();
        let eye = pose.translation_mm;
        let forward = pose.forward();
        let near = camera.near_mm as f32;
        let far = camera.far_mm as f32;
        let mut order: Vec<(f32, usize)> = Vec::new();
        for lm in &self.landmarks {
            out.push(project_one(
                lm,
                camera,
                lens,
                bvh,
                &camera_from_world,
                eye,
                forward,
                near,
                far,
                &mut order,
            ));
        }
    }

    /// Labels of every landmark from `pose`, in landmark order.
    pub fn labels(&self, camera: &Camera, bvh: &Bvh, pose: &Pose) -> Vec<LandmarkLabel> {
        let lens = camera.lens();
        let mut projections = Vec::with_capacity(self.landmarks.len());
        self.project(camera, &lens, bvh, pose, &mut projections);
        self.landmarks
            .iter()
            .zip(&projections)
            .map(|(lm, p)| LandmarkLabel {
                branch: lm.name.clone(),
                visible: p.is_some(),
                u: p.map_or(0.0, |p| p.uv.x),
                v: p.map_or(0.0, |p| p.uv.y),
            })
            .collect()
    }
}

#[expect(
    clippy::too_many_arguments,
    reason = "hot inner helper; the values are precomputed once per pose"
)]
fn project_one(
    lm: &SampledLandmark,
    camera: &Camera,
    lens: &Lens,
    bvh: &Bvh,
    camera_from_world: &Pose,
    eye: Vec3,
    forward: Vec3,
    near: f32,
    far: f32,
    order: &mut Vec<(f32, usize)>,
) -> Option<Projection> {
    // Cull the whole branch when its bounding sphere is behind the camera or out of range.
    let to_center = lm.center_mm - eye;
    if to_center.dot(forward) < near - lm.radius_mm || to_center.length() - lm.radius_mm > far {
        return None;
    }
    order.clear();
    order.extend(
        lm.samples_mm
            .iter()
            .enumerate()
            .map(|(i, p)| (p.distance(eye), i)),
    );
    // Furthest first; ties broken by sample index so the order is total and deterministic.
    order.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    for &(distance_mm, i) in order.iter() {
        if distance_mm > far {
            continue;
        }
        let p_world = lm.samples_mm[i];
        let p_camera = camera_from_world.transform_point(p_world);
        if p_camera.z < near {
            continue;
        }
        let Some(uv) = lens.project(p_camera) else {
            continue;
        };
        if !Lens::in_image(uv, camera.width, camera.height) {
            continue;
        }
        let dir = (p_world - eye) / distance_mm.max(f32::MIN_POSITIVE);
        // Stop just short of the point so a wall exactly at the point does not hide it.
        if bvh.occluded(eye, dir, distance_mm * (1.0 - 1e-4)) {
            continue;
        }
        return Some(Projection { uv, distance_mm });
    }
    None
}

/// Everything the ground truth says about one pose.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameLabels {
    /// Branch-level location of the camera: the name of the nearest named branch containing it
    /// (the branch itself or its nearest named ancestor); `None` outside the airway.
    pub branch: Option<String>,
    /// One label per landmark, in landmark order.
    pub landmarks: Vec<LandmarkLabel>,
    /// Ids of every branch (named or not) with a visible centerline point, ascending.
    pub visible_branches: Vec<BranchId>,
}

/// Computes [`FrameLabels`] for `pose`. `camera_branch` is the branch containing the camera
/// (from `Airway::branch_at`); `all` is [`LandmarkSet::all_branches`] of the same tree.
pub fn frame_labels(
    tree: &AirwayTree,
    landmarks: &LandmarkSet,
    all: &LandmarkSet,
    camera: &Camera,
    bvh: &Bvh,
    pose: &Pose,
    camera_branch: Option<BranchId>,
) -> FrameLabels {
    let lens = camera.lens();
    let mut projections = Vec::with_capacity(all.landmarks.len());
    all.project(camera, &lens, bvh, pose, &mut projections);
    let visible_branches = all
        .landmarks
        .iter()
        .zip(&projections)
        .filter(|(_, p)| p.is_some())
        .map(|(lm, _)| lm.branch)
        .collect();
    FrameLabels {
        branch: camera_branch
            .and_then(|id| tree.named_ancestor(id))
            .and_then(|b| b.name.clone()),
        landmarks: landmarks.labels(camera, bvh, pose),
        visible_branches,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::anatomy::{Branch, TreeParams};
    use crate::raycast::shapes::closed_cylinder;
    use glam::Quat;

    fn branch(id: BranchId, name: &str, points_mm: Vec<Vec3>) -> Branch {
        let n = points_mm.len();
        Branch {
            id,
            name: Some(name.to_owned()),
            parent: None,
            children: Vec::new(),
            generation: 0,
            horsfield_order: 1,
            lobe: None,
            points_mm,
            radii_mm: vec![1.0; n],
        }
    }

    /// A closed cylinder of radius 5 mm around z from 0 to 100 mm, a camera at z = 10 looking
    /// along +z, and four hand-made "centerlines":
    /// - `Axis`: along the axis from z = 20 to 90 → fully visible; furthest point (0, 0, 90) on
    ///   the optical axis projects to the principal point;
    /// - `Behind`: z from 0 to 8, behind the camera → invisible;
    /// - `Outside`: parallel to the axis at x = 8 mm, beyond the wall → occluded;
    /// - `Exit`: from (0, 0, 40) to (20.05, 0, 40), leaving through the wall at x ≈ 5 → the furthest
    ///   visible sample is the last one inside the wall.
    #[test]
    fn visibility_and_furthest_point_match_hand_computed_answers() {
        let mesh = closed_cylinder(5.0, 100.0, 256, 50, 0);
        let bvh = Bvh::new(&mesh).expect("valid mesh");
        let camera = Camera::default_bronchoscope();
        let tree = AirwayTree {
            seed: 1,
            params: TreeParams::adult(),
            branches: vec![
                branch(
                    0,
                    "Axis",
                    vec![Vec3::new(0.0, 0.0, 20.0), Vec3::new(0.0, 0.0, 90.0)],
                ),
                branch(
                    1,
                    "Behind",
                    vec![Vec3::new(0.0, 0.0, 0.5), Vec3::new(0.0, 0.0, 8.0)],
                ),
                branch(
                    2,
                    "Outside",
                    vec![Vec3::new(8.0, 0.0, 20.0), Vec3::new(8.0, 0.0, 60.0)],
                ),
                branch(
                    3,
                    "Exit",
                    vec![Vec3::new(0.0, 0.0, 40.0), Vec3::new(20.05, 0.0, 40.0)],
                ),
            ],
        };
        let set = LandmarkSet::with_spacing(&tree, 0.1);
        let pose = Pose::new(Quat::IDENTITY, Vec3::new(0.0, 0.0, 10.0));
        let labels = set.labels(&camera, &bvh, &pose);
        let by_name = |n: &str| labels.iter().find(|l| l.branch == n).expect("label");

        let axis = by_name("Axis");
        assert!(axis.visible);
        assert!((axis.u - camera.cx as f32).abs() < 1e-3, "{axis:?}");
        assert!((axis.v - camera.cy as f32).abs() < 1e-3, "{axis:?}");
        assert!(!by_name("Behind").visible);
        assert!(!by_name("Outside").visible);

        let exit = by_name("Exit");
        assert!(exit.visible);
        // The wall at angle 0 is a vertex of the 256-gon, at exactly 5 mm. 20.05 mm resampled at
        // ≤ 0.1 mm gives 201 steps of 0.09975 mm, so sample 50 (x = 4.9875) is the last inside
        // and sample 51 (x = 5.087) is behind the wall; it projects at the distorted image of
        // (4.9875, 0, 30) in the camera frame.
        let last_inside = Vec3::new(0.0, 0.0, 40.0).lerp(Vec3::new(20.05, 0.0, 40.0), 50.0 / 201.0);
        assert!((last_inside.x - 4.9875).abs() < 1e-4);
        let expected = camera
            .project(last_inside - Vec3::new(0.0, 0.0, 10.0))
            .expect("in view");
        assert!(
            (exit.u - expected.x).abs() < 1e-3,
            "{exit:?} vs {expected:?}"
        );
        assert!(
            (exit.v - expected.y).abs() < 1e-3,
            "{exit:?} vs {expected:?}"
        );
    }

    #[test]
    fn projection_respects_range_and_all_branches_lists_unnamed() {
        let mesh = closed_cylinder(5.0, 100.0, 64, 20, 0);
        let bvh = Bvh::new(&mesh).expect("valid mesh");
        let mut camera = Camera::default_bronchoscope();
        camera.far_mm = 30.0;
        let mut far = branch(
            0,
            "Far",
            vec![Vec3::new(0.0, 0.0, 60.0), Vec3::new(0.0, 0.0, 90.0)],
        );
        let mut unnamed = far.clone();
        unnamed.id = 1;
        unnamed.name = None;
        unnamed.parent = Some(0);
        far.children = vec![1];
        let tree = AirwayTree {
            seed: 1,
            params: TreeParams::adult(),
            branches: vec![far, unnamed],
        };
        let pose = Pose::new(Quat::IDENTITY, Vec3::new(0.0, 0.0, 10.0));
        let labels = LandmarkSet::new(&tree).labels(&camera, &bvh, &pose);
        assert_eq!(labels.len(), 1, "only named branches are landmarks");
        assert!(!labels[0].visible, "beyond far_mm");
        camera.far_mm = 200.0;
        let all = LandmarkSet::all_branches(&tree);
        let fl = frame_labels(
            &tree,
            &LandmarkSet::new(&tree),
            &all,
            &camera,
            &bvh,
            &pose,
            Some(1),
        );
        assert_eq!(fl.visible_branches, vec![0, 1]);
        assert_eq!(
            fl.branch.as_deref(),
            Some("Far"),
            "unnamed branch reports its named parent"
        );
    }
}
