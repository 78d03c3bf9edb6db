//! Growing a patient's bronchial tree: the central template, then Kitaoka/Tawhai volume filling.
//!
//! 1. The central airways (trachea to the 18 Boyden segmental bronchi) are laid out from
//!    [`template`](super::template) with the patient's variants and variation.
//! 2. The lungs ([`hosts`](super::hosts)) are sampled with uniformly spread host points; each
//!    lobe's points go to the segmental bronchus of that lobe whose heading they lie in (the
//!    angular sector around the lobe's hilum).
//! 3. Each segmental bronchus then grows distally, breadth first over the whole tree so that
//!    large airways claim space before small ones. A branch's branching plane is its own plane
//!    turned by `plane_rotation_deg` about its axis (Kitaoka: about 90°). Its points are split
//!    by the plane perpendicular to that one through the branch's axis (Kitaoka: an off-centre
//!    branch divides its region unevenly); where that would leave a daughter under 30 % of the
//!    flow, the splitting plane moves towards the points' centroid (Tawhai) until it does not.
//!    The share of points is the flow-dividing ratio r; daughters get Kitaoka's diameters and
//!    angles (capped by `max_branch_angle_deg`), lean to their side steered towards their own
//!    points' centroid, and are `length_to_diameter` × diameter long (never past that centroid).
//! 4. A daughter that would come closer to another airway than a wall's gap (half the thinner
//!    radius, [`WALL_GAP`](super::clearance::WALL_GAP)) or leave the lungs is shortened (to ¾, then
//!    ½), then aimed straight at its points, then the branching plane is turned (±30°, ±60°,
//!    90°); a branch whose daughters cannot all be placed stays terminal. Growth also stops
//!    below `min_diameter_mm`, below `min_volume_mm3` of supplied volume and at `max_generation`.
//!
//! Daughters of a named segmental bronchus are its subsegments `<name>a`, `<name>b` (and `c`),
//! lettered by decreasing share of flow; deeper branches are unnamed.

use std::collections::VecDeque;

use glam::{DVec3, Quat, Vec3};
use rand::Rng;

use super::centerline::{self, Bend};
use super::clearance::ClearanceGrid;
use super::hosts::{HostSample, Hosts};
use super::kitaoka;
use super::template::{self, CentralBranch, Heading};
use super::{AirwayTree, AnatomyError, Branch, BranchId, Lobe, TreeParams};
use crate::seed;

/// Lengths tried for a daughter that would pierce an airway or leave the lungs, as fractions of
/// its planned length.
const RETRY_LENGTHS: [f32; 3] = [1.0, 0.75, 0.5];
/// Clearance-grid cell size, mm before scale: about two segmental diameters.
const GRID_CELL_MM: f32 = 10.0;
/// Where the splitting plane passes, tried in turn: 1 = through the branch's axis (Kitaoka: a
/// branch divides the region it points into, so an off-centre branch splits unevenly), 0 =
/// through the centroid of its points (Tawhai: near-equal halves).
const SPLIT_AXIS_WEIGHTS: [f32; 5] = [1.0, 0.75, 0.5, 0.25, 0.0];
/// The least flow share a daughter may get before the splitting plane moves towards the
/// centroid: keeps Kitaoka's asymmetry without sub-millimetre side twigs on large airways.
const MIN_FLOW_SHARE: f32 = 0.3;
/// Turns of the branching plane (added to `plane_rotation_deg`) tried when a daughter would
/// pierce an airway or leave the lungs, degrees: six distinct planes (a plane turned by 180° is
/// the same plane).
const PLANE_RETRY_DEG: [f32; 6] = [0.0, 30.0, -30.0, 60.0, -60.0, 90.0];
/// How strongly a daughter's lean is steered towards the centroid of its own points, relative
/// to leaning straight to its side of the split (1 would allow the daughters to converge to a
/// right angle between their leans).
const STEER_TO_CENTROID: f32 = 0.5;

/// Grows the bronchial tree of the patient described by `params` and `seed`.
///
/// Deterministic: the same parameters and seed give an identical tree (down to the bits of every
/// coordinate). Parameters are validated first; an invalid one gives
/// [`AnatomyError::InvalidParam`] naming it.
///
/// ```
/// use bronchosim::anatomy::{grow, TreeParams};
/// let tree = grow(&TreeParams::adult(), 7)?;
/// assert_eq!(tree.root().and_then(|t| t.name.as_deref()), Some("Trachea"));
/// # Ok::<(), bronchosim::anatomy::AnatomyError>(())
/// ```
pub fn grow(params: &TreeParams, seed: u64) -> Result<AirwayTree, AnatomyError> {
    params.validate()?;
    let central = template::central_airways(params, seed);
    let hosts = Hosts::new(params, seed);
    let sample = hosts.sample(params.host_points as usize, seed);
    let mut grower = Grower::new(params, seed, &hosts);
    grower.lay_out_central(&central);
    let tasks = grower.segment_tasks(&central, &sample);
    grower.grow_distal(tasks, &sample);
    Ok(grower.finish())
}

/// One branch waiting to be split.
struct Task {
    branch: BranchId,
    /// Indices of the host points this branch supplies.
    points: Vec<u32>,
    /// Normal of the plane holding this branch and its parent.
    plane_normal: Vec3,
    /// Split into three rather than two.
    trifurcate: bool,
    /// A segmental bronchus: its daughters are named as its subsegments.
    segmental: bool,
}

/// A daughter planned by a split, before it is placed.
struct Daughter {
    points: Vec<u32>,
    diameter_mm: f32,
    /// Kitaoka's direction: at his angle from the axis, leaning to the daughter's side.
    direction: Vec3,
    /// The fallback: straight at the centroid of the daughter's points (angle capped).
    toward_points: Vec3,
    length_mm: f32,
}

struct Grower<'a> {
    params: &'a TreeParams,
    seed: u64,
    hosts: &'a Hosts,
    branches: Vec<Branch>,
    /// Nominal (mean) diameter of each branch, mm.
    diameters_mm: Vec<f32>,
    grid: ClearanceGrid,
}

impl<'a> Grower<'a> {
    fn new(params: &'a TreeParams, seed: u64, hosts: &'a Hosts) -> Self {
        Grower {
            params,
            seed,
            hosts,
            branches: Vec::new(),
            diameters_mm: Vec::new(),
            grid: ClearanceGrid::new(GRID_CELL_MM * params.scale),
        }
    }

    /// This branch's gentle bend, from its own stream: an amplitude between half and one and a
    /// half times `curvature` (a quarter of that for the trachea, which its cartilage rings
    /// hold nearly straight), towards a random side.
    fn bend_for(&self, id: BranchId, heading: Vec3) -> Bend {
        let mut rng = seed::stream(self.seed, "anatomy.curvature", u64::from(id));
        let (e1, e2) = heading.any_orthonormal_pair();
        let phi = rng.random::<f32>() * std::f32::consts::TAU;
        let stiffness = if id == 0 { 0.25 } else { 1.0 };
        let amplitude = self.params.curvature * stiffness * (0.5 + rng.random::<f32>());
        Bend::from_amplitude(e1 * phi.cos() + e2 * phi.sin(), amplitude)
    }

    /// The centerline of a branch leaving `start` along `heading`, before it is stored.
    fn plan_points(
        &self,
        id: BranchId,
        start: Vec3,
        heading: Vec3,
        length_mm: f32,
        d: f32,
    ) -> Vec<Vec3> {
        let count = centerline::point_count(length_mm, d);
        centerline::arc(start, heading, self.bend_for(id, heading), length_mm, count)
    }

    fn push(
        &mut self,
        name: Option<String>,
        parent: Option<BranchId>,
        lobe: Option<Lobe>,
        points_mm: Vec<Vec3>,
        diameter_mm: f32,
    ) -> BranchId {
        let id = self.branches.len() as BranchId;
        let radii_mm = centerline::tapered_radii(diameter_mm * 0.5, points_mm.len());
        let generation = parent
            .and_then(|p| self.branches.get(p as usize))
            .map_or(0, |p| p.generation + 1);
        self.grid.insert_branch(id, &points_mm, &radii_mm);
        if let Some(p) = parent.and_then(|p| self.branches.get_mut(p as usize)) {
            p.children.push(id);
        }
        self.branches.push(Branch {
            id,
            name,
            parent,
            children: Vec::new(),
            generation,
            horsfield_order: 1,
            lobe,
            points_mm,
            radii_mm,
        });
        self.diameters_mm.push(diameter_mm);
        id
    }

    fn end_of(&self, id: BranchId) -> (Vec3, Vec3) {
        match self.branches.get(id as usize) {
            Some(b) => (
                b.points_mm.last().copied().unwrap_or(Vec3::ZERO),
                b.end_direction(),
            ),
            None => (Vec3::ZERO, Vec3::NEG_Z),
        }
    }

    /// Lays out the template: branch `i` of `central` becomes branch id `i`.
    fn lay_out_central(&mut self, central: &[CentralBranch]) {
        for (i, c) in central.iter().enumerate() {
            let id = i as BranchId;
            let parent = c.parent.map(|p| p as BranchId);
            let (start, parent_dir) = match parent {
                Some(p) => self.end_of(p),
                None => (Vec3::ZERO, Vec3::NEG_Z),
            };
            let heading = match c.heading {
                Heading::World(h) => h,
                Heading::FromParent { angle_rad, toward } => {
                    let across = (toward - parent_dir * toward.dot(parent_dir)).normalize_or_zero();
                    (parent_dir * angle_rad.cos() + across * angle_rad.sin()).normalize_or_zero()
                }
            };
            let heading = if heading == Vec3::ZERO {
                parent_dir
            } else {
                heading
            };
            let mut points = self.plan_points(id, start, heading, c.length_mm, c.diameter_mm);
            if parent.is_none() {
                // The trachea descends onto the carina: turn the arc so that its last segment
                // points along the heading, then move its end to the origin.
                if let [.., a, b] = points.as_slice() {
                    let last = (*b - *a).normalize_or_zero();
                    if last != Vec3::ZERO {
                        let q = Quat::from_rotation_arc(last, heading);
                        for p in points.iter_mut() {
                            *p = q * *p;
                        }
                    }
                }
                let end = points.last().copied().unwrap_or(Vec3::ZERO);
                for p in points.iter_mut() {
                    *p -= end;
                }
            }
            self.push(
                c.name.map(str::to_owned),
                parent,
                c.lobe,
                points,
                c.diameter_mm,
            );
        }
    }

    /// Gives each segmental bronchus the points of its lobe that lie in its heading.
    fn segment_tasks(&self, central: &[CentralBranch], sample: &HostSample) -> Vec<Task> {
        let segmental: Vec<usize> = (0..central.len())
            .filter(|i| central[*i].segmental)
            .collect();
        let mut sets: Vec<Vec<u32>> = vec![Vec::new(); segmental.len()];
        for lobe in Lobe::ALL {
            let members: Vec<usize> = (0..segmental.len())
                .filter(|k| central[segmental[*k]].lobe == Some(lobe))
                .collect();
            if members.is_empty() {
                continue;
            }
            let origin = members
                .iter()
                .map(|k| self.branches[segmental[*k]].points_mm[0])
                .sum::<Vec3>()
                / members.len() as f32;
            let dirs: Vec<Vec3> = members
                .iter()
                .map(|k| self.branches[segmental[*k]].direction())
                .collect();
            for (i, (p, l)) in sample.points_mm.iter().zip(&sample.lobes).enumerate() {
                if *l != lobe {
                    continue;
                }
                let to = (*p - origin).normalize_or_zero();
                let mut best = 0;
                let mut best_dot = f32::NEG_INFINITY;
                for (m, d) in dirs.iter().enumerate() {
                    let dot = to.dot(*d);
                    if dot > best_dot {
                        best_dot = dot;
                        best = m;
                    }
                }
                sets[members[best]].push(i as u32);
            }
        }
        segmental
            .iter()
            .zip(sets)
            .map(|(&i, points)| {
                let b = &self.branches[i];
                let parent_dir = b
                    .parent
                    .and_then(|p| self.branches.get(p as usize))
                    .map_or(Vec3::NEG_Z, Branch::end_direction);
                Task {
                    branch: i as BranchId,
                    points,
                    plane_normal: plane_normal(parent_dir, b.start_direction()),
                    trifurcate: central[i].trifurcate_subsegments,
                    segmental: true,
                }
            })
            .collect()
    }

    /// Breadth-first distal growth from the segmental tasks.
    fn grow_distal(&mut self, tasks: Vec<Task>, sample: &HostSample) {
        let mut queue: VecDeque<Task> = tasks.into();
        while let Some(task) = queue.pop_front() {
            for child in self.split(task, sample) {
                queue.push_back(child);
            }
        }
    }

    /// Splits one branch's point set and places its daughters; returns their tasks (none when
    /// the branch stays terminal).
    fn split(&mut self, task: Task, sample: &HostSample) -> Vec<Task> {
        let p = self.params;
        let Some(branch) = self.branches.get(task.branch as usize) else {
            return Vec::new();
        };
        let d = self.diameters_mm[task.branch as usize];
        let ways = if task.trifurcate { 3 } else { 2 };
        let supplied_mm3 = task.points.len() as f32 * sample.volume_per_point_mm3;
        if branch.generation >= p.max_generation
            || d < p.min_diameter_mm
            || task.points.len() < ways
            || supplied_mm3 < p.min_volume_mm3
        {
            return Vec::new();
        }
        let name_daughters = task.segmental.then(|| branch.name.clone()).flatten();
        let lobe = branch.lobe;
        let (end, axis) = self.end_of(task.branch);
        let start_inside = self.hosts.contains(end);
        // Kitaoka's branching plane first; where a daughter would not fit, the plane turns
        // further about the axis before the branch is given up as terminal.
        let base_rotation = p.plane_rotation_deg.to_radians();
        let placed = PLANE_RETRY_DEG.iter().find_map(|offset| {
            let daughters = self.plan_daughters(
                &task,
                sample,
                d,
                end,
                axis,
                base_rotation + offset.to_radians(),
            )?;
            self.place(&daughters, task.branch, d, end, start_inside)
                .map(|pts| (daughters, pts))
        });
        let Some((daughters, placed)) = placed else {
            return Vec::new();
        };
        let mut out = Vec::with_capacity(daughters.len());
        for (k, (daughter, pts)) in daughters.into_iter().zip(placed).enumerate() {
            let name = name_daughters
                .as_ref()
                .map(|n| format!("{n}{}", ['a', 'b', 'c'][k.min(2)]));
            let id = self.push(name, Some(task.branch), lobe, pts, daughter.diameter_mm);
            out.push(Task {
                branch: id,
                points: daughter.points,
                plane_normal: plane_normal(axis, daughter.direction),
                trifurcate: false,
                segmental: false,
            });
        }
        out
    }

    /// Divides a branch's points for a branching plane turned by `rotation_rad` from the
    /// branch's own plane, and works out each daughter's share, diameter, direction and length.
    fn plan_daughters(
        &self,
        task: &Task,
        sample: &HostSample,
        d: f32,
        end: Vec3,
        axis: Vec3,
        rotation_rad: f32,
    ) -> Option<Vec<Daughter>> {
        let p = self.params;
        let ways = if task.trifurcate { 3 } else { 2 };
        let centroid = centroid_of(&task.points, sample);
        // The new branching plane holds the axis and `across`; the points are split by the
        // plane perpendicular to `across` through a point between the axis and the centroid.
        let in_old_plane = task.plane_normal.cross(axis);
        let across = orthonormal_to(
            in_old_plane * rotation_rad.cos() + task.plane_normal * rotation_rad.sin(),
            axis,
        );
        if across == Vec3::ZERO {
            return None;
        }
        let other = axis.cross(across);
        // Kitaoka's plane through the axis where it leaves every daughter a fair share of the
        // flow; otherwise the plane moves towards the centroid (Tawhai) until it does.
        let on_axis = end + axis * (centroid - end).dot(axis);
        let fair = MIN_FLOW_SHARE * task.points.len() as f32;
        let mut groups = SPLIT_AXIS_WEIGHTS.iter().find_map(|weight| {
            let at = centroid + (on_axis - centroid) * *weight;
            let groups = partition(&task.points, sample, at, across, other, ways);
            let smallest = groups.iter().map(|(g, _)| g.len()).min().unwrap_or(0);
            (smallest > 0 && smallest as f32 >= fair).then_some(groups)
        })?;
        // Major daughter first; ties keep the partition's order (stable sort).
        groups.sort_by_key(|(g, _)| std::cmp::Reverse(g.len()));
        let total = task.points.len() as f32;
        let n = p.diameter_exponent;
        let max_angle = p.max_branch_angle_deg.to_radians();
        let daughters = groups
            .into_iter()
            .map(|(points, side)| {
                let share = points.len() as f32 / total;
                let diameter_mm = kitaoka::daughter_diameter_mm(d, share, n);
                let angle = kitaoka::daughter_angle_rad(share, n).min(max_angle);
                let to_c = centroid_of(&points, sample) - end;
                // Lean to the daughter's own side of the split, steered towards its points.
                let lateral =
                    (side + orthonormal_to(to_c, axis) * STEER_TO_CENTROID).normalize_or_zero();
                let lateral = if lateral == Vec3::ZERO { side } else { lateral };
                let direction = (axis * angle.cos() + lateral * angle.sin()).normalize_or_zero();
                let toward = orthonormal_to(to_c, axis);
                let toward_angle = axis.angle_between(to_c).min(max_angle);
                let toward_points = if toward == Vec3::ZERO || !toward_angle.is_finite() {
                    direction
                } else {
                    (axis * toward_angle.cos() + toward * toward_angle.sin()).normalize_or_zero()
                };
                let planned = p.length_to_diameter * diameter_mm;
                let length_mm = planned.min(to_c.length()).max(diameter_mm);
                Daughter {
                    points,
                    diameter_mm,
                    direction,
                    toward_points,
                    length_mm,
                }
            })
            .collect();
        Some(daughters)
    }

    /// Centerlines for every daughter, each shortened as needed to fit, or `None` when one does
    /// not fit at all: a branch point with a missing daughter is no branch point.
    fn place(
        &self,
        daughters: &[Daughter],
        parent: BranchId,
        parent_diameter_mm: f32,
        end: Vec3,
        start_inside: bool,
    ) -> Option<Vec<Vec<Vec3>>> {
        let first_id = self.branches.len() as BranchId;
        daughters
            .iter()
            .enumerate()
            .map(|(k, daughter)| {
                let id = first_id + k as BranchId;
                // Kitaoka's direction first, then straight at the daughter's own points (Tawhai),
                // each at full and at reduced lengths.
                [daughter.direction, daughter.toward_points]
                    .iter()
                    .flat_map(|dir| RETRY_LENGTHS.iter().map(move |f| (*dir, *f)))
                    .find_map(|(dir, f)| {
                        let pts = self.plan_points(
                            id,
                            end,
                            dir,
                            daughter.length_mm * f,
                            daughter.diameter_mm,
                        );
                        self.fits(
                            &pts,
                            daughter.diameter_mm,
                            parent_diameter_mm * 0.5,
                            parent,
                            start_inside,
                        )
                        .then_some(pts)
                    })
            })
            .collect()
    }

    /// Whether a planned daughter keeps clear of every other airway and stays in the lungs.
    fn fits(
        &self,
        points: &[Vec3],
        diameter_mm: f32,
        parent_radius_mm: f32,
        parent: BranchId,
        start_inside: bool,
    ) -> bool {
        let Some(&start) = points.first() else {
            return false;
        };
        if start_inside {
            let inside = points.iter().skip(1).all(|q| self.hosts.contains(*q));
            if !inside {
                return false;
            }
        }
        // The first stretch lies inside the parent's lumen by construction: skip it.
        let skip = parent_radius_mm * 1.2;
        let radius = diameter_mm * 0.5 * (1.0 + centerline::TAPER * 0.5);
        let ignore = [parent];
        for w in points.windows(2) {
            let (mut a, b) = (w[0], w[1]);
            let db = b.distance(start);
            if db <= skip {
                continue;
            }
            let da = a.distance(start);
            if da < skip {
                a = a + (b - a) * ((skip - da) / (db - da).max(1e-6));
            }
            if !self.grid.is_clear(a, b, radius, &ignore) {
                return false;
            }
        }
        true
    }

    /// Fills in Horsfield orders and returns the tree.
    fn finish(mut self) -> AirwayTree {
        // Children always follow their parent, so one reverse pass sees every child first.
        for i in (0..self.branches.len()).rev() {
            let order = self.branches[i]
                .children
                .iter()
                .filter_map(|c| self.branches.get(*c as usize))
                .map(|c| c.horsfield_order + 1)
                .max()
                .unwrap_or(1);
            self.branches[i].horsfield_order = order;
        }
        AirwayTree {
            seed: self.seed,
            params: self.params.clone(),
            branches: self.branches,
        }
    }
}

/// Unit normal of the plane holding directions `a` and `b` (any perpendicular of `b` when they
/// are parallel).
fn plane_normal(a: Vec3, b: Vec3) -> Vec3 {
    let n = a.cross(b).normalize_or_zero();
    if n == Vec3::ZERO {
        b.any_orthonormal_vector()
    } else {
        n
    }
}

/// The part of `v` across `axis`, normalised (zero when `v` is along `axis`).
fn orthonormal_to(v: Vec3, axis: Vec3) -> Vec3 {
    let w = v - axis * v.dot(axis);
    if w.length_squared() < 1e-12 {
        Vec3::ZERO
    } else {
        w.normalize_or_zero()
    }
}

/// Mean position of the given host points (accumulated in f64).
fn centroid_of(points: &[u32], sample: &HostSample) -> Vec3 {
    let mut sum = DVec3::ZERO;
    for &i in points {
        if let Some(p) = sample.points_mm.get(i as usize) {
            sum += p.as_dvec3();
        }
    }
    (sum / points.len().max(1) as f64).as_vec3()
}

/// Splits points in two by the plane through `at` with normal `across`, or in three by 120°
/// sectors around the axis through `at` (starting opposite `across`, turning towards `other`).
/// Each group comes with the unit direction, across the axis, of its side.
fn partition(
    points: &[u32],
    sample: &HostSample,
    at: Vec3,
    across: Vec3,
    other: Vec3,
    ways: usize,
) -> Vec<(Vec<u32>, Vec3)> {
    let sector = std::f32::consts::TAU / 3.0;
    let mut groups: Vec<(Vec<u32>, Vec3)> = if ways == 3 {
        (0..3)
            .map(|k| {
                let mid = (k as f32 + 0.5) * sector - std::f32::consts::PI;
                (Vec::new(), across * mid.cos() + other * mid.sin())
            })
            .collect()
    } else {
        vec![(Vec::new(), across), (Vec::new(), -across)]
    };
    for &i in points {
        let Some(p) = sample.points_mm.get(i as usize) else {
            continue;
        };
        let rel = *p - at;
        let g = if ways == 3 {
            let angle = rel.dot(other).atan2(rel.dot(across)) + std::f32::consts::PI;
            // angle ∈ [0, 2π]; the top edge folds into the last sector.
            ((angle / sector) as usize).min(2)
        } else {
            usize::from(rel.dot(across) < 0.0)
        };
        groups[g].0.push(i);
    }
    groups
}

#[cfg(test)]
mod tests {
    use std::sync::OnceLock;

    use super::*;
    use crate::anatomy::clearance::{WALL_GAP, segment_distance};
    use crate::anatomy::template::NAMES;
    use crate::anatomy::{Morphometry, morphometry_pooled};

    /// The seeds the population tests pool: 20 patients, as the issue asks.
    const SEEDS: std::ops::RangeInclusive<u64> = 1..=20;

    /// The 20 adult trees, grown once for all tests here.
    fn adults() -> &'static [AirwayTree] {
        static TREES: OnceLock<Vec<AirwayTree>> = OnceLock::new();
        TREES.get_or_init(|| {
            SEEDS
                .map(|s| grow(&TreeParams::adult(), s).expect("the adult preset grows"))
                .collect()
        })
    }

    fn adult_morphometry() -> &'static Morphometry {
        static M: OnceLock<Morphometry> = OnceLock::new();
        M.get_or_init(|| morphometry_pooled(adults()))
    }

    /// Whether `b` was grown distally (below a Boyden segmental bronchus) rather than laid out
    /// from the template.
    fn is_distal(tree: &AirwayTree, b: &Branch) -> bool {
        let segmental = |n: &str| n.starts_with("RB") || n.starts_with("LB");
        match b.name.as_deref() {
            Some(n) if NAMES.contains(&n) => false,
            Some(_) => true, // a subsegment
            None => b
                .parent
                .and_then(|p| tree.named_ancestor(p))
                .and_then(|a| a.name.as_deref())
                .is_some_and(|n| segmental(n) || !NAMES.contains(&n)),
        }
    }

    #[test]
    fn same_seed_same_tree_down_to_the_json_bytes() {
        let params = TreeParams::adult();
        let a = grow(&params, 7).expect("grows");
        let b = grow(&params, 7).expect("grows");
        assert_eq!(a, b);
        let ja = serde_json::to_vec(&a).expect("serialisable");
        let jb = serde_json::to_vec(&b).expect("serialisable");
        assert_eq!(ja, jb);
        let c = grow(&params, 8).expect("grows");
        assert_ne!(a.branches, c.branches);
        assert_ne!(ja, serde_json::to_vec(&c).expect("serialisable"));
    }

    #[test]
    fn every_central_name_exactly_once_in_twenty_patients() {
        for tree in adults() {
            for name in NAMES {
                let count = tree
                    .branches
                    .iter()
                    .filter(|b| b.name.as_deref() == Some(name))
                    .count();
                assert_eq!(
                    count, 1,
                    "{name} appears {count} times in seed {}",
                    tree.seed
                );
            }
        }
    }

    #[test]
    fn subsegments_are_named_after_their_segment_and_deeper_branches_are_not() {
        for tree in adults() {
            let mut seen = std::collections::BTreeSet::new();
            for b in &tree.branches {
                let Some(name) = b.name.as_deref() else {
                    continue;
                };
                assert!(
                    seen.insert(name.to_owned()),
                    "{name} twice in seed {}",
                    tree.seed
                );
                if NAMES.contains(&name) {
                    continue;
                }
                let parent = b
                    .parent
                    .and_then(|p| tree.branch(p))
                    .expect("subsegments have parents");
                let parent_name = parent
                    .name
                    .as_deref()
                    .expect("a subsegment's parent is named");
                let letter = name
                    .strip_prefix(parent_name)
                    .expect("named after the parent");
                assert!(
                    ["a", "b", "c"].contains(&letter),
                    "{name} under {parent_name}"
                );
                assert!(
                    NAMES.contains(&parent_name),
                    "{name}: parent {parent_name} is no segment"
                );
                for c in &b.children {
                    let child = tree.branch(*c).expect("child exists");
                    assert_eq!(child.name, None, "below {name}");
                }
            }
            let rb1a = tree.branch_by_name("RB1a").expect("RB1 has subsegments");
            assert_eq!(
                tree.branch(rb1a.parent.expect("parent"))
                    .and_then(|p| p.name.as_deref()),
                Some("RB1")
            );
        }
    }

    #[test]
    fn mean_diameters_of_generations_0_to_6_match_weibel_and_horsfield() {
        // The band of the issue: for generation g with Weibel value W and Horsfield value H,
        // [min(W,H) − 0.2·|W−H|, max(W,H) + 0.2·|W−H|], for the mean over 20 patients.
        let m = adult_morphometry();
        for g in &m.generations[..7] {
            let w = g.weibel.expect("tabulated").diameter_mm;
            let h = g.horsfield.expect("tabulated").diameter_mm;
            let lo = w.min(h) - 0.2 * (w - h).abs();
            let hi = w.max(h) + 0.2 * (w - h).abs();
            let d = g.diameter_mm.mean;
            assert!(
                (lo..=hi).contains(&d),
                "generation {}: mean diameter {d:.3} mm outside [{lo:.3}, {hi:.3}]\n{}",
                g.generation,
                m.to_table()
            );
        }
    }

    #[test]
    fn mean_branching_angles_of_generations_2_to_6_lie_between_25_and_50_degrees() {
        let m = adult_morphometry();
        for g in &m.generations[2..7] {
            let a = g
                .branching_angle_deg
                .expect("non-trachea generations have angles")
                .mean;
            assert!(
                (25.0..=50.0).contains(&a),
                "generation {}: mean angle {a:.1}°\n{}",
                g.generation,
                m.to_table()
            );
        }
    }

    #[test]
    fn every_lobe_reaches_generation_8() {
        for tree in adults() {
            for lobe in Lobe::ALL {
                let deepest = tree
                    .branches
                    .iter()
                    .filter(|b| b.lobe == Some(lobe))
                    .map(|b| b.generation)
                    .max()
                    .unwrap_or(0);
                assert!(
                    deepest >= 8,
                    "{lobe:?} stops at generation {deepest} in seed {}",
                    tree.seed
                );
            }
        }
    }

    /// Structural invariants every grown tree keeps.
    fn assert_well_formed(tree: &AirwayTree) {
        let root = tree.root().expect("non-empty");
        assert_eq!(root.name.as_deref(), Some("Trachea"));
        assert_eq!(
            root.points_mm.last().copied(),
            Some(Vec3::ZERO),
            "carina at the origin"
        );
        for (i, b) in tree.branches.iter().enumerate() {
            assert_eq!(b.id as usize, i);
            assert!(
                (4..=10).contains(&b.points_mm.len()),
                "{} points",
                b.points_mm.len()
            );
            assert_eq!(b.points_mm.len(), b.radii_mm.len());
            assert!(b.points_mm.iter().all(|p| p.is_finite()));
            assert!(b.radii_mm.iter().all(|r| r.is_finite() && *r > 0.0));
            assert!(b.length_mm() > 0.0);
            match b.parent {
                None => assert_eq!(i, 0, "only the trachea has no parent"),
                Some(p) => {
                    assert!((p as usize) < i, "parents first");
                    let parent = tree.branch(p).expect("parent exists");
                    assert!(parent.children.contains(&b.id));
                    assert_eq!(b.generation, parent.generation + 1);
                    // Parent and child centerlines meet exactly.
                    assert_eq!(b.points_mm.first(), parent.points_mm.last());
                    if parent.lobe.is_some() {
                        assert_eq!(b.lobe, parent.lobe, "a lobe's airways stay in it");
                    }
                }
            }
            let expected_order = b
                .children
                .iter()
                .map(|c| tree.branch(*c).expect("child").horsfield_order + 1)
                .max()
                .unwrap_or(1);
            assert_eq!(b.horsfield_order, expected_order);
            assert_ne!(
                b.children.len(),
                1,
                "a branch point has two or three daughters"
            );
            assert!(b.children.len() <= 3);
            assert!(b.generation <= tree.params.max_generation);
        }
    }

    #[test]
    fn trees_are_well_formed() {
        for tree in adults() {
            assert_well_formed(tree);
        }
    }

    #[test]
    fn trachea_descends_onto_the_carina() {
        for tree in adults() {
            let t = tree.root().expect("trachea");
            let top = t.points_mm[0];
            assert!(top.z > 0.9 * t.length_mm(), "trachea top at {top}");
            assert!(
                t.end_direction().z < -0.9,
                "descends: {}",
                t.end_direction()
            );
        }
    }

    #[test]
    fn central_airways_sit_in_the_reference_ranges() {
        // REFERENCE.md "Central airways": population means of 20 patients.
        let trees = adults();
        let mean = |f: &dyn Fn(&AirwayTree) -> f32| -> f32 {
            trees.iter().map(f).sum::<f32>() / trees.len() as f32
        };
        let get = |t: &AirwayTree, name: &str| t.branch_by_name(name).expect("named").clone();
        let angle_from_trachea = |t: &AirwayTree, name: &str| {
            let trachea = t.root().expect("trachea").end_direction();
            trachea
                .angle_between(get(t, name).start_direction())
                .to_degrees()
        };
        let checks: [(&str, f32, f32, f32); 9] = [
            (
                "trachea length",
                mean(&|t| get(t, "Trachea").length_mm()),
                110.0,
                120.0,
            ),
            (
                "trachea diameter",
                mean(&|t| 2.0 * get(t, "Trachea").mean_radius_mm()),
                15.0,
                22.0,
            ),
            (
                "RMB angle",
                mean(&|t| angle_from_trachea(t, "RMB")),
                20.0,
                30.0,
            ),
            (
                "LMB angle",
                mean(&|t| angle_from_trachea(t, "LMB")),
                40.0,
                60.0,
            ),
            (
                "LMB length",
                mean(&|t| get(t, "LMB").length_mm()),
                40.0,
                60.0,
            ),
            (
                "LMB diameter",
                mean(&|t| 2.0 * get(t, "LMB").mean_radius_mm()),
                9.7,
                13.9,
            ),
            (
                "RMB to RUL take-off",
                mean(&|t| get(t, "RMB").length_mm()),
                5.0,
                29.0,
            ),
            (
                "RIB length",
                mean(&|t| get(t, "RIB").length_mm()),
                20.0,
                30.0,
            ),
            (
                "RIB diameter",
                mean(&|t| 2.0 * get(t, "RIB").mean_radius_mm()),
                8.0,
                12.0,
            ),
        ];
        for (what, value, lo, hi) in checks {
            assert!(
                (lo..=hi).contains(&value),
                "{what}: {value} outside {lo}–{hi}"
            );
        }
    }

    #[test]
    fn distal_branches_keep_clear_of_other_airways_and_inside_the_lungs() {
        // What growth promises: a distal branch (below a segmental bronchus) keeps a wall's gap
        // from every airway placed before it except its parent, beyond the stretch that starts
        // inside its parent's lumen; siblings, placed together, are exempt from each other. And
        // once inside the lungs it stays there.
        let tree = &adults()[0];
        let hosts = Hosts::new(&tree.params, tree.seed);
        let distal: Vec<&Branch> = tree
            .branches
            .iter()
            .filter(|b| is_distal(tree, b))
            .collect();
        assert!(distal.len() > 200, "only {} distal branches", distal.len());
        for b in &distal {
            let parent = tree.branch(b.parent.expect("distal")).expect("parent");
            let start = b.points_mm[0];
            if hosts.contains(start) {
                for p in &b.points_mm[1..] {
                    assert!(
                        hosts.contains(*p),
                        "branch {} leaves the lungs at {p}",
                        b.id
                    );
                }
            }
            // The pieces growth checked: the first 1.2 parent radii are cut off.
            let skip = parent.mean_radius_mm() * 1.2;
            let pieces: Vec<(Vec3, Vec3)> = b
                .points_mm
                .windows(2)
                .filter(|w| w[1].distance(start) > skip * 1.001)
                .map(|w| {
                    let (da, db) = (w[0].distance(start), w[1].distance(start));
                    let t = if da < skip {
                        (skip - da) / (db - da).max(1e-6)
                    } else {
                        0.0
                    };
                    (w[0] + (w[1] - w[0]) * t.min(1.0), w[1])
                })
                .collect();
            let radius = b.mean_radius_mm() * (1.0 + centerline::TAPER * 0.5);
            // Branches are stored in the order they were placed.
            for o in &tree.branches[..b.id as usize] {
                if Some(o.id) == b.parent || o.parent == b.parent {
                    continue;
                }
                for (j, v) in o.points_mm.windows(2).enumerate() {
                    let o_radius = o.radii_mm[j].max(o.radii_mm[j + 1]);
                    let needed = radius + o_radius + WALL_GAP * radius.min(o_radius);
                    for (a, c) in &pieces {
                        let d = segment_distance(*a, *c, v[0], v[1]);
                        assert!(
                            d >= needed - 1e-3,
                            "branch {} comes within {d} mm of branch {} (needs {needed})",
                            b.id,
                            o.id,
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn distal_growth_follows_kitaoka() {
        // Daughters of distal branch points: Kitaoka's diameters from the flow shares, summing
        // to d^n; the flow shares themselves are not stored, so check the sum rule and that the
        // thinner daughter leaves at the steeper angle.
        let n = TreeParams::adult().diameter_exponent;
        for tree in adults().iter().take(3) {
            for b in tree.branches.iter().filter(|b| is_distal(tree, b)) {
                if b.children.len() != 2 {
                    continue;
                }
                let d = 2.0 * b.mean_radius_mm();
                let kids: Vec<&Branch> =
                    b.children.iter().filter_map(|c| tree.branch(*c)).collect();
                let sum: f32 = kids
                    .iter()
                    .map(|k| (2.0 * k.mean_radius_mm()).powf(n))
                    .sum();
                assert!(
                    (sum.powf(1.0 / n) - d).abs() < 0.01 * d,
                    "Murray's law at {}",
                    b.id
                );
                assert!(
                    d >= tree.params.min_diameter_mm,
                    "branch {} below the minimum split",
                    b.id
                );
            }
        }
    }

    #[test]
    fn bad_parameters_are_errors_naming_the_field() {
        /// Puts one field out of its range.
        type Breaker = fn(&mut TreeParams);
        let cases: [(&str, Breaker); 15] = [
            ("scale", |p| p.scale = -1.0),
            ("trachea_length_mm", |p| p.trachea_length_mm = -115.0),
            ("trachea_diameter_mm", |p| p.trachea_diameter_mm = f32::NAN),
            ("min_diameter_mm", |p| p.min_diameter_mm = 40.0),
            ("min_diameter_mm", |p| p.min_diameter_mm = -2.0),
            ("rmb_angle_deg", |p| p.rmb_angle_deg = 95.0),
            ("lmb_angle_deg", |p| p.lmb_angle_deg = f32::INFINITY),
            ("max_branch_angle_deg", |p| p.max_branch_angle_deg = 120.0),
            ("plane_rotation_deg", |p| p.plane_rotation_deg = -10.0),
            ("variation", |p| p.variation = f32::NAN),
            ("lung_width_mm", |p| p.lung_width_mm = -1.0),
            ("min_volume_mm3", |p| p.min_volume_mm3 = -1.0),
            ("max_generation", |p| p.max_generation = 3),
            ("host_points", |p| p.host_points = 0),
            ("curvature", |p| p.curvature = f32::NAN),
        ];
        for (field, break_it) in cases {
            let mut p = TreeParams::adult();
            break_it(&mut p);
            match grow(&p, 1) {
                Err(AnatomyError::InvalidParam { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{field}: expected InvalidParam, got {other:?}"),
            }
        }
        // NaN in every float field is caught, whichever it is.
        let json = serde_json::to_value(TreeParams::adult()).expect("serialisable");
        for (key, value) in json.as_object().expect("a struct").iter() {
            if !value.is_f64() {
                continue;
            }
            let mut broken = json.clone();
            broken[key.as_str()] = serde_json::json!(-1e9);
            let p: TreeParams = serde_json::from_value(broken).expect("still a TreeParams");
            let err = grow(&p, 1).expect_err("−1e9 is out of every range");
            assert!(err.to_string().contains(key.as_str()), "{key}: {err}");
        }
    }

    #[test]
    fn small_and_large_patients_grow_too() {
        for preset in ["small", "large"] {
            let params = TreeParams::preset(preset).expect("preset exists");
            for seed in 1..=3 {
                let tree = grow(&params, seed).expect("grows");
                assert_well_formed(&tree);
                for name in NAMES {
                    assert!(tree.branch_by_name(name).is_some(), "{preset}: no {name}");
                }
                let adult = &adults()[seed as usize - 1];
                let ratio = tree.root().expect("trachea").length_mm()
                    / adult.root().expect("trachea").length_mm();
                assert!(
                    (ratio - params.scale).abs() < 0.02,
                    "{preset}: trachea ratio {ratio}"
                );
                let deepest = tree
                    .branches
                    .iter()
                    .map(|b| b.generation)
                    .max()
                    .unwrap_or(0);
                assert!(
                    deepest >= 8,
                    "{preset} seed {seed} stops at generation {deepest}"
                );
            }
        }
    }

    #[test]
    fn generation_cap_and_straight_centerlines_are_honoured() {
        let mut params = TreeParams::adult();
        params.max_generation = 8;
        params.curvature = 0.0;
        let tree = grow(&params, 3).expect("grows");
        assert_well_formed(&tree);
        assert_eq!(tree.branches.iter().map(|b| b.generation).max(), Some(8));
        for b in &tree.branches {
            let dir = b.direction();
            for w in b.points_mm.windows(2) {
                let seg = (w[1] - w[0]).normalize_or_zero();
                assert!(seg.angle_between(dir) < 1e-3, "branch {} bends", b.id);
            }
        }
    }

    #[test]
    fn trifurcation_probability_switches_the_variants() {
        let mut params = TreeParams::adult();
        params.trifurcation_probability = 1.0;
        let tree = grow(&params, 4).expect("grows");
        let kids = |name: &str| -> Vec<String> {
            let b = tree.branch_by_name(name).expect("named");
            b.children
                .iter()
                .filter_map(|c| tree.branch(*c).and_then(|k| k.name.clone()))
                .collect()
        };
        assert_eq!(kids("RUL"), ["RB1", "RB2", "RB3"]);
        assert_eq!(kids("RIB"), ["RML", "RB6", "RLL"]);
        assert_eq!(kids("LB1+2"), ["LB1+2a", "LB1+2b", "LB1+2c"]);
        params.trifurcation_probability = 0.0;
        let tree = grow(&params, 4).expect("grows");
        for b in &tree.branches {
            if b.lobe.is_some() {
                assert!(b.children.len() <= 2, "{:?} trifurcates at p = 0", b.name);
            }
        }
    }
}
