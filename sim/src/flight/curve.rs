//! The scope's path through one branch: the branch centerline resampled at a fixed spacing,
//! with a smooth entry from the parent, a twist-free frame and the room the wall leaves.
//!
//! Curves are built per branch, not per route, and each depends only on the branch and its
//! ancestors. So two routes that share branches share those curves exactly (bit for bit): a
//! withdrawal back to a carina and a re-entry into another daughter switches routes at a point
//! where both give the same pose.

use glam::{Quat, Vec3};

use crate::airway::Airway;
use crate::anatomy::{Branch, BranchId};

/// Spacing of the resampled curve vertices along the raw centerline, millimetres: fine enough
/// that the chords stay within a few hundredths of a millimetre of the smooth entry curve.
pub(super) const VERTEX_SPACING_MM: f32 = 0.25;

/// One branch's curve, vertices at raw arc length `i × VERTEX_SPACING_MM` from the branch start
/// (the last one at the branch's full length).
#[derive(Clone, Debug)]
pub(super) struct BranchCurve {
    /// Vertex positions, LPS millimetres.
    pub points_mm: Vec<Vec3>,
    /// Unit tangents, proximal to distal; vertex 0 takes the parent's last tangent, so the
    /// tangent is continuous across branch points.
    pub tangents: Vec<Vec3>,
    /// Unit normals transported along the curve without twist (rotation-minimising frame),
    /// continuing the parent's: the scope's "down" before roll.
    pub normals: Vec<Vec3>,
    /// Lumen radius of the tree at each vertex, millimetres.
    pub radii_mm: Vec<f32>,
    /// Distance from each vertex to the wall, millimetres (0 where the vertex is not inside the
    /// mesh; the radius when the airway has no mesh).
    pub clearance_mm: Vec<f32>,
    /// Raw centerline length, millimetres (the arc-length measure of this curve).
    pub length_mm: f64,
}

/// What the curve gives at one arc length.
#[derive(Clone, Copy, Debug)]
pub(super) struct CurvePoint {
    /// Position on the curve, LPS millimetres.
    pub point_mm: Vec3,
    /// Unit tangent.
    pub tangent: Vec3,
    /// Unit normal, perpendicular to `tangent`.
    pub normal: Vec3,
    /// Tree lumen radius, millimetres.
    pub radius_mm: f32,
    /// A lower bound of the wall distance at `point_mm`, millimetres, continuous along the
    /// curve.
    pub clearance_mm: f32,
}

/// Cumulative raw arc lengths of a polyline.
fn cumulative(points: &[Vec3]) -> Vec<f32> {
    let mut acc = 0.0f32;
    let mut out = Vec::with_capacity(points.len());
    out.push(0.0);
    for w in points.windows(2) {
        acc += w[0].distance(w[1]);
        out.push(acc);
    }
    out
}

/// Point and radius of a polyline at raw arc length `u` (clamped to its ends).
fn polyline_at(points: &[Vec3], radii: &[f32], cum: &[f32], u: f32) -> (Vec3, f32) {
    let last = points.len() - 1;
    let i = cum.partition_point(|&c| c <= u).clamp(1, last) - 1;
    let len = cum[i + 1] - cum[i];
    let f = if len > 0.0 {
        ((u - cum[i]) / len).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (
        points[i].lerp(points[i + 1], f),
        radii[i] + (radii[i + 1] - radii[i]) * f,
    )
}

/// Cubic Hermite interpolation from `p0` (tangent `m0`) to `p1` (tangent `m1`), `tau` in 0..1.
fn hermite(p0: Vec3, m0: Vec3, p1: Vec3, m1: Vec3, tau: f32) -> Vec3 {
    let t2 = tau * tau;
    let t3 = t2 * tau;
    p0 * (2.0 * t3 - 3.0 * t2 + 1.0)
        + m0 * (t3 - 2.0 * t2 + tau)
        + p1 * (-2.0 * t3 + 3.0 * t2)
        + m1 * (t3 - t2)
}

/// Any unit vector perpendicular to `t`, preferring the projection of `hint`.
fn perpendicular(t: Vec3, hint: Vec3) -> Vec3 {
    (hint - t * hint.dot(t))
        .try_normalize()
        .or_else(|| (Vec3::X - t * t.x).try_normalize())
        .unwrap_or(Vec3::Y)
}

impl BranchCurve {
    /// Builds the curve of `branch`; `parent` is the parent's curve (`None` for the root),
    /// whose last tangent and normal this curve continues.
    pub fn build(airway: &Airway, branch: &Branch, parent: Option<&BranchCurve>) -> BranchCurve {
        let raw = &branch.points_mm;
        let cum = cumulative(raw);
        let length = cum.last().copied().unwrap_or(0.0);
        let count = ((length / VERTEX_SPACING_MM).ceil() as usize).max(1) + 1;
        let u_at = |i: usize| (i as f32 * VERTEX_SPACING_MM).min(length);
        let mut points = Vec::with_capacity(count);
        let mut radii = Vec::with_capacity(count);
        for i in 0..count {
            let (p, r) = polyline_at(raw, &branch.radii_mm, &cum, u_at(i));
            points.push(p);
            radii.push(r);
        }
        // A smooth entry: the scope cannot turn a corner at the branch point, so the first
        // stretch of a daughter is a Hermite curve leaving in the parent's direction and
        // joining the daughter's centerline a couple of radii in.
        let start_tangent = parent.and_then(|p| p.tangents.last().copied());
        if let Some(t0) = start_tangent {
            let blend = (3.0 * radii[0]).clamp(3.0, 10.0).min(0.5 * length);
            if blend > VERTEX_SPACING_MM {
                let (q, _) = polyline_at(raw, &branch.radii_mm, &cum, blend);
                let (qa, _) = polyline_at(raw, &branch.radii_mm, &cum, blend - 0.5);
                let (qb, _) = polyline_at(raw, &branch.radii_mm, &cum, blend + 0.5);
                let tq = (qb - qa).try_normalize().unwrap_or(t0);
                let p0 = points[0];
                // The radius, too, starts at the parent's, so the offset bound is continuous.
                let r0 = parent
                    .and_then(|p| p.radii_mm.last().copied())
                    .unwrap_or(radii[0]);
                for (i, (p, r)) in points.iter_mut().zip(radii.iter_mut()).enumerate() {
                    let u = u_at(i);
                    if u >= blend {
                        break;
                    }
                    let tau = u / blend;
                    *p = hermite(p0, t0 * blend, q, tq * blend, tau);
                    let w = tau * tau * (3.0 - 2.0 * tau);
                    *r = r0 + (*r - r0) * w;
                }
            }
        }
        let n = points.len();
        let mut tangents = Vec::with_capacity(n);
        for i in 0..n {
            let a = points[i.saturating_sub(1)];
            let b = points[(i + 1).min(n - 1)];
            tangents.push(
                (b - a)
                    .try_normalize()
                    .unwrap_or_else(|| branch.direction()),
            );
        }
        if let Some(t0) = start_tangent {
            tangents[0] = t0;
        }
        let mut normals = Vec::with_capacity(n);
        // The root starts with "down" = posterior (+y, LPS): the patient lies supine and the
        // image's up is anterior, as bronchoscopists hold the scope.
        let n0 = match parent.and_then(|p| p.normals.last().copied()) {
            Some(n0) => n0,
            None => perpendicular(tangents[0], Vec3::Y),
        };
        normals.push(n0);
        for i in 1..n {
            let turn = Quat::from_rotation_arc(tangents[i - 1], tangents[i]);
            normals.push(perpendicular(tangents[i], turn * normals[i - 1]));
        }
        let clearance = points
            .iter()
            .zip(&radii)
            .map(|(p, r)| match airway.signed_distance_to_wall_mm(*p) {
                Some(d) => d.max(0.0),
                None => *r,
            })
            .collect();
        BranchCurve {
            points_mm: points,
            tangents,
            normals,
            radii_mm: radii,
            clearance_mm: clearance,
            length_mm: f64::from(length),
        }
    }

    /// The curve at raw arc length `u_mm` from the branch start (clamped to the branch).
    pub fn at(&self, u_mm: f64) -> CurvePoint {
        let last = self.points_mm.len() - 1;
        let u = u_mm.clamp(0.0, self.length_mm) as f32;
        let i = ((u / VERTEX_SPACING_MM) as usize).min(last.saturating_sub(1));
        let j = (i + 1).min(last);
        let u0 = i as f32 * VERTEX_SPACING_MM;
        let u1 = (j as f32 * VERTEX_SPACING_MM).min(self.length_mm as f32);
        let f = if u1 > u0 {
            ((u - u0) / (u1 - u0)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let tangent = self.tangents[i]
            .lerp(self.tangents[j], f)
            .try_normalize()
            .unwrap_or(self.tangents[i]);
        let normal = perpendicular(tangent, self.normals[i].lerp(self.normals[j], f));
        // The wall distance is 1-Lipschitz, so at a fraction f along a chord of length L it is
        // at least d_i − f·L and d_j − (1 − f)·L; their f-weighted mean is the lerp of the
        // vertex distances less 2f(1 − f)·L, a bound that is continuous in u.
        let chord = self.points_mm[i].distance(self.points_mm[j]);
        let clearance = self.clearance_mm[i] + (self.clearance_mm[j] - self.clearance_mm[i]) * f
            - 2.0 * f * (1.0 - f) * chord;
        CurvePoint {
            point_mm: self.points_mm[i].lerp(self.points_mm[j], f),
            tangent,
            normal,
            radius_mm: self.radii_mm[i] + (self.radii_mm[j] - self.radii_mm[i]) * f,
            clearance_mm: clearance.max(0.0),
        }
    }
}

/// Branch curves built on demand, parents first, indexed by branch id.
#[derive(Clone, Debug, Default)]
pub(super) struct Curves {
    by_branch: Vec<Option<BranchCurve>>,
}

impl Curves {
    /// Makes sure the curve of `id` and of all its ancestors exist.
    pub fn ensure(&mut self, airway: &Airway, id: BranchId) {
        let tree = airway.tree();
        if self.by_branch.len() < tree.branches.len() {
            self.by_branch.resize(tree.branches.len(), None);
        }
        for b in tree.path_from_root(id) {
            if self.by_branch[b as usize].is_some() {
                continue;
            }
            let Some(branch) = tree.branch(b) else {
                continue;
            };
            let parent = branch
                .parent
                .and_then(|p| self.by_branch.get(p as usize))
                .and_then(Option::as_ref);
            let curve = BranchCurve::build(airway, branch, parent);
            self.by_branch[b as usize] = Some(curve);
        }
    }

    /// The curve of `id`; `ensure` must have been called for it.
    pub fn get(&self, id: BranchId) -> &BranchCurve {
        self.by_branch
            .get(id as usize)
            .and_then(Option::as_ref)
            .expect("Curves::ensure is called for every branch of every leg before use")
    }
}
