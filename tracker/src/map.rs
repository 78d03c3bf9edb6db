//! What the tracker knows of the airway, built once per airway: the scene its virtual
//! bronchoscope renders, the paper's landmarks, the tree and its centerlines, and lookups by
//! branch name.
//!
//! Everything here comes from a loaded airway (mesh + centerlines + names), so the tracker runs
//! unchanged on a real patient's airway: nothing of the simulation's ground truth is kept.

use std::collections::BTreeMap;

use bronchosim::airway::Airway;
use bronchosim::anatomy::{AirwayTree, BranchId};
use bronchosim::labels::LandmarkSet;
use bronchosim::render::{Appearance, MucosaTexture, Scene};
use glam::Vec3;

use crate::tracker::TrackerError;

/// A branch centerline with its radii and arc lengths, for the centerline term and for
/// re-initialisation poses.
#[derive(Clone, Debug, PartialEq)]
pub struct Centerline {
    /// Points, proximal to distal, LPS mm.
    pub points_mm: Vec<Vec3>,
    /// Lumen radius at each point, mm.
    pub radii_mm: Vec<f32>,
    /// Arc length from the first point to each point, mm.
    pub along_mm: Vec<f32>,
}

/// The nearest point of one centerline to a query point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CenterlinePoint {
    /// Distance from the query point, mm.
    pub distance_mm: f32,
    /// Lumen radius there (interpolated), mm.
    pub radius_mm: f32,
    /// Unit tangent of the segment there, proximal to distal.
    pub tangent: Vec3,
}

impl Centerline {
    fn new(points_mm: &[Vec3], radii_mm: &[f32]) -> Self {
        let mut along_mm = Vec::with_capacity(points_mm.len());
        let mut total = 0.0;
        for (i, p) in points_mm.iter().enumerate() {
            if i > 0 {
                total += p.distance(points_mm[i - 1]);
            }
            along_mm.push(total);
        }
        Self {
            points_mm: points_mm.to_vec(),
            radii_mm: radii_mm.to_vec(),
            along_mm,
        }
    }

    /// Arc length, mm.
    pub fn length_mm(&self) -> f32 {
        self.along_mm.last().copied().unwrap_or(0.0)
    }

    /// The point at `fraction` (0..1) of the arc length and the unit tangent there; `None` for a
    /// centerline without a segment of positive length.
    pub fn at_fraction(&self, fraction: f32) -> Option<(Vec3, Vec3)> {
        let target = fraction.clamp(0.0, 1.0) * self.length_mm();
        let segment = self
            .along_mm
            .windows(2)
            .position(|w| target <= w[1] && w[1] > w[0])
            .or_else(|| self.along_mm.windows(2).rposition(|w| w[1] > w[0]))?;
        let (a, b) = (self.points_mm[segment], self.points_mm[segment + 1]);
        let (s0, s1) = (self.along_mm[segment], self.along_mm[segment + 1]);
        let t = ((target - s0) / (s1 - s0)).clamp(0.0, 1.0);
        Some((a.lerp(b, t), (b - a).try_normalize()?))
    }

    /// The nearest point to `p_mm` (first segment on ties); `None` for a centerline without
    /// segments. Allocation-free: the centerline term calls it per cost evaluation.
    pub fn nearest(&self, p_mm: Vec3) -> Option<CenterlinePoint> {
        let mut best: Option<CenterlinePoint> = None;
        for (i, w) in self.points_mm.windows(2).enumerate() {
            let delta = w[1] - w[0];
            let len_sq = delta.length_squared();
            let t = if len_sq > 0.0 {
                ((p_mm - w[0]).dot(delta) / len_sq).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let distance_mm = p_mm.distance(w[0] + delta * t);
            if best.is_none_or(|b| distance_mm < b.distance_mm) {
                let radius_mm = self.radii_mm[i] + (self.radii_mm[i + 1] - self.radii_mm[i]) * t;
                best = Some(CenterlinePoint {
                    distance_mm,
                    radius_mm,
                    tangent: delta.try_normalize().unwrap_or(Vec3::ZERO),
                });
            }
        }
        best
    }
}

/// Everything the tracker knows of an airway, built once ([`TrackerMap::new`]) and shared by
/// any number of trackers.
#[derive(Clone, Debug)]
pub struct TrackerMap {
    airway: Airway,
    scene: Scene,
    landmarks: LandmarkSet,
    /// Landmark index (into `landmarks.landmarks`) by branch name.
    landmark_by_name: BTreeMap<String, usize>,
    /// Nearest named strict ancestor of each branch, by id.
    named_parent: Vec<Option<BranchId>>,
    /// Depth of each branch in the tree of named branches (0 for the trachea).
    named_depth: Vec<u32>,
    /// Whether each branch is an unnamed trunk: no name, but a named branch below it.
    trunk: Vec<bool>,
    centerlines: Vec<Centerline>,
}

impl TrackerMap {
    /// Builds the map of `airway`: the render scene (the wall's BVH), the landmarks of the paper
    /// (one per named branch, sampled as [`LandmarkSet::new`] samples them, so the expected
    /// projections equal the ground-truth labels at the true pose), and the centerlines.
    pub fn new(airway: &Airway) -> Result<Self, TrackerError> {
        let tree = airway.tree();
        if airway.mesh().triangles.is_empty() {
            return Err(TrackerError::EmptyMesh);
        }
        let scene = Scene::of_airway(airway, Appearance::default(), MucosaTexture::flat())?;
        let landmarks = LandmarkSet::new(tree);
        let landmark_by_name = landmarks
            .landmarks
            .iter()
            .enumerate()
            .map(|(i, lm)| (lm.name.clone(), i))
            .collect();
        let named_parent: Vec<Option<BranchId>> = tree
            .branches
            .iter()
            .map(|b| b.parent.and_then(|p| tree.named_ancestor(p)).map(|a| a.id))
            .collect();
        // Parents precede children, so one pass in id order fills the depths.
        let mut named_depth = vec![0u32; tree.branches.len()];
        for b in &tree.branches {
            named_depth[b.id as usize] = named_parent[b.id as usize]
                .map_or(0, |p| named_depth[p as usize] + u32::from(b.name.is_some()));
        }
        // Children follow their parents, so one pass in reverse id order sees every subtree first.
        let mut named_below = vec![false; tree.branches.len()];
        for b in tree.branches.iter().rev() {
            named_below[b.id as usize] = b.children.iter().any(|&c| {
                tree.branch(c).is_some_and(|c| c.name.is_some()) || named_below[c as usize]
            });
        }
        let trunk = tree
            .branches
            .iter()
            .map(|b| b.name.is_none() && named_below[b.id as usize])
            .collect();
        let centerlines = tree
            .branches
            .iter()
            .map(|b| Centerline::new(&b.points_mm, &b.radii_mm))
            .collect();
        Ok(Self {
            airway: airway.clone(),
            scene,
            landmarks,
            landmark_by_name,
            named_parent,
            named_depth,
            trunk,
            centerlines,
        })
    }

    /// The airway the map was built from.
    pub fn airway(&self) -> &Airway {
        &self.airway
    }

    /// The bronchial tree.
    pub fn tree(&self) -> &AirwayTree {
        self.airway.tree()
    }

    /// The scene the cost renders (the airway mesh and its BVH).
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// The landmarks (one per named branch, in id order).
    pub fn landmarks(&self) -> &LandmarkSet {
        &self.landmarks
    }

    /// Index into [`Self::landmarks`] of the landmark named `name`.
    pub fn landmark_index(&self, name: &str) -> Option<usize> {
        self.landmark_by_name.get(name).copied()
    }

    /// The id of the branch named `name`.
    pub fn branch_id(&self, name: &str) -> Option<BranchId> {
        self.landmark_index(name)
            .map(|i| self.landmarks.landmarks[i].branch)
    }

    /// The name of branch `id`, if it has one.
    pub fn branch_name(&self, id: BranchId) -> Option<&str> {
        self.tree().branch(id).and_then(|b| b.name.as_deref())
    }

    /// The nearest named strict ancestor of branch `id`.
    pub fn named_parent(&self, id: BranchId) -> Option<BranchId> {
        self.named_parent.get(id as usize).copied().flatten()
    }

    /// Depth of branch `id` among the named branches (trachea 0, main bronchi 1, ...).
    pub fn named_depth(&self, id: BranchId) -> u32 {
        self.named_depth.get(id as usize).copied().unwrap_or(0)
    }

    /// Where a branch-level location `id` can put the camera: `id` itself and the unnamed trunks
    /// below it down to the next named branches (a trunk has no landmark of its own, so a camera
    /// in the stem shared by RB1 and RB2 sees only named descendants of RUL and is located in
    /// RUL), proximal first, into `out`.
    pub fn location_region(&self, id: BranchId, out: &mut Vec<BranchId>) {
        out.clear();
        out.push(id);
        let mut next = 0;
        while let Some(&b) = out.get(next) {
            next += 1;
            if let Some(branch) = self.tree().branch(b) {
                let trunks = branch.children.iter().copied();
                out.extend(trunks.filter(|&c| self.trunk.get(c as usize) == Some(&true)));
            }
        }
    }

    /// The centerline of branch `id`.
    pub fn centerline(&self, id: BranchId) -> Option<&Centerline> {
        self.centerlines.get(id as usize)
    }

    /// The branch whose centerline is nearest to `p_mm` (`None` for a non-finite point).
    pub fn nearest_branch(&self, p_mm: Vec3) -> Option<BranchId> {
        self.airway.nearest_centerline(p_mm).map(|hit| hit.branch)
    }
}
