//! Per-triangle geometry: the watertight ray/triangle test and the closest point on a triangle.

use glam::Vec3;

/// A ray prepared for the watertight test of Woop, Benthin and Wald (2013), "Watertight
/// Ray/Triangle Intersection", JCGT 2(1): its origin and the [`RayShear`] of its direction.
#[derive(Clone, Copy, Debug)]
pub(crate) struct WatertightRay {
    pub origin: Vec3,
    shear: RayShear,
}

/// The axis permutation and shear that map a ray direction to +z, for corners given relative to
/// the ray's origin: the part of a [`WatertightRay`] that differs between the rays of one eye.
///
/// The permutation and shear are stored as three row vectors so a corner transforms with three
/// dot products and no data-dependent indexing: row 0 is `e_kx − Sx·e_kz`, row 1 `e_ky − Sy·e_kz`,
/// row 2 `Sz·e_kz`. The zero entries add exact zeros, so every coordinate rounds exactly as the
/// paper's `A[kx] − Sx·A[kz]` does, and shared edges stay watertight.
#[derive(Clone, Copy, Debug)]
pub(crate) struct RayShear {
    row_x: Vec3,
    row_y: Vec3,
    row_z: Vec3,
}

/// A hit of one triangle: distance along the (unit or not) direction and the barycentric weights
/// of the second and third corners.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct TriangleHit {
    pub t: f32,
    pub u: f32,
    pub v: f32,
}

impl WatertightRay {
    /// A ray that is never intersected (fills unused packet slots).
    pub const PLACEHOLDER: WatertightRay = WatertightRay {
        origin: Vec3::ZERO,
        shear: RayShear {
            row_x: Vec3::ZERO,
            row_y: Vec3::ZERO,
            row_z: Vec3::ZERO,
        },
    };

    /// Prepares `origin + t·dir`; `dir` need not be unit length but must not be zero.
    pub fn new(origin: Vec3, dir: Vec3) -> Self {
        Self {
            origin,
            shear: RayShear::new(dir),
        }
    }

    /// Intersects the triangle `(a, b, c)` (either side), accepting `t` in `(t_min, t_max]` (the
    /// closed upper end lets closest-hit searches break exact ties by triangle index).
    /// Edges and vertices shared by two triangles are never missed by both (the test is
    /// watertight); a ray exactly through a shared edge may report both.
    #[inline(always)]
    pub fn intersect(
        &self,
        a: Vec3,
        b: Vec3,
        c: Vec3,
        t_min: f32,
        t_max: f32,
    ) -> Option<TriangleHit> {
        let o = self.origin;
        self.shear.intersect(a - o, b - o, c - o, t_min, t_max)
    }
}

/// The paper's axis permutation `[kx, ky, kz]` of `dir` (`kz` the dimension where it is
/// largest) and its shear `[Sx, Sy, Sz]`: what [`RayShear`] writes as rows and
/// [`super::block::LaneShear`] keeps as indices.
#[inline(always)]
pub(crate) fn permutation(dir: Vec3) -> ([usize; 3], [f32; 3]) {
    let a = dir.abs();
    let d = dir.to_array();
    // kz: the dimension where the direction is largest; kx and ky follow it cyclically.
    let kz = if a.x >= a.y && a.x >= a.z {
        0
    } else if a.y >= a.z {
        1
    } else {
        2
    };
    let (mut kx, mut ky) = [(1, 2), (2, 0), (0, 1)][kz];
    // Swap to keep the winding (and so the sign of the determinant) consistent.
    if d[kz] < 0.0 {
        std::mem::swap(&mut kx, &mut ky);
    }
    ([kx, ky, kz], [d[kx] / d[kz], d[ky] / d[kz], 1.0 / d[kz]])
}

impl RayShear {
    /// Prepares the direction `dir`; it need not be unit length but must not be zero.
    pub fn new(dir: Vec3) -> Self {
        let ([kx, ky, kz], [sx, sy, sz]) = permutation(dir);
        // Each entry is the matrix form's `e_k − S·e_kz` (or `Sz·e_kz`) written out, operation for
        // operation, so that zeros keep their signs and a NaN shear spreads as it did: no axis
        // vectors are built, which made this a fifth of a rasterised frame's cost.
        let mut row_x = [0.0; 3];
        let mut row_y = [0.0; 3];
        let mut row_z = [0.0; 3];
        row_x[kx] = 1.0 - 0.0 * sx;
        row_x[ky] = 0.0 - 0.0 * sx;
        row_x[kz] = 0.0 - sx;
        row_y[kx] = 0.0 - 0.0 * sy;
        row_y[ky] = 1.0 - 0.0 * sy;
        row_y[kz] = 0.0 - sy;
        row_z[kx] = 0.0 * sz;
        row_z[ky] = 0.0 * sz;
        row_z[kz] = sz;
        Self {
            row_x: Vec3::from_array(row_x),
            row_y: Vec3::from_array(row_y),
            row_z: Vec3::from_array(row_z),
        }
    }

    /// The three edge functions of the triangle `(a, b, c)` (corners relative to the origin) in
    /// the ray's sheared frame, redone in f64 when one of them is exactly zero in f32.
    #[inline(always)]
    fn edge_functions(&self, a: Vec3, b: Vec3, c: Vec3) -> (f32, f32, f32) {
        let ax = self.row_x.dot(a);
        let ay = self.row_y.dot(a);
        let bx = self.row_x.dot(b);
        let by = self.row_y.dot(b);
        let cx = self.row_x.dot(c);
        let cy = self.row_y.dot(c);
        let e_u = cx * by - cy * bx;
        let e_v = ax * cy - ay * cx;
        let e_w = bx * ay - by * ax;
        // On an edge in f32: redo the edge functions in f64 so the decision is exact enough.
        if e_u == 0.0 || e_v == 0.0 || e_w == 0.0 {
            return (
                (f64::from(cx) * f64::from(by) - f64::from(cy) * f64::from(bx)) as f32,
                (f64::from(ax) * f64::from(cy) - f64::from(ay) * f64::from(cx)) as f32,
                (f64::from(bx) * f64::from(ay) - f64::from(by) * f64::from(ax)) as f32,
            );
        }
        (e_u, e_v, e_w)
    }

    /// `t·det` of the hit with edge functions `e` (the determinant is their sum).
    #[inline(always)]
    fn scaled_t(&self, a: Vec3, b: Vec3, c: Vec3, (e_u, e_v, e_w): (f32, f32, f32)) -> f32 {
        let az = self.row_z.dot(a);
        let bz = self.row_z.dot(b);
        let cz = self.row_z.dot(c);
        e_u * az + e_v * bz + e_w * cz
    }

    /// [`WatertightRay::intersect`] with the corners already relative to the ray's origin
    /// (`corner − origin`, rounded as that method rounds it), so that the rays of one eye can
    /// share them.
    #[inline(always)]
    pub fn intersect(
        &self,
        a: Vec3,
        b: Vec3,
        c: Vec3,
        t_min: f32,
        t_max: f32,
    ) -> Option<TriangleHit> {
        let (e_u, e_v, e_w) = self.edge_functions(a, b, c);
        if (e_u < 0.0 || e_v < 0.0 || e_w < 0.0) && (e_u > 0.0 || e_v > 0.0 || e_w > 0.0) {
            return None;
        }
        let det = e_u + e_v + e_w;
        if det == 0.0 {
            return None;
        }
        let t_scaled = self.scaled_t(a, b, c, (e_u, e_v, e_w));
        // Compare t·det against the range without dividing (sign-aware).
        if det > 0.0 {
            if t_scaled <= t_min * det || t_scaled > t_max * det {
                return None;
            }
        } else if t_scaled >= t_min * det || t_scaled < t_max * det {
            return None;
        }
        let inv_det = 1.0 / det;
        Some(TriangleHit {
            t: t_scaled * inv_det,
            u: e_v * inv_det,
            v: e_w * inv_det,
        })
    }
}

/// The point of triangle `(a, b, c)` closest to `p` (Ericson, *Real-Time Collision Detection*,
/// 5.1.5), by Voronoi regions so that degenerate triangles still give a point on them.
pub(crate) fn closest_point_on_triangle(p: Vec3, a: Vec3, b: Vec3, c: Vec3) -> Vec3 {
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(ap);
    let d2 = ac.dot(ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = p - b;
    let d3 = ab.dot(bp);
    let d4 = ac.dot(bp);
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let denom = d1 - d3;
        let v = if denom > 0.0 { d1 / denom } else { 0.0 };
        return a + ab * v;
    }
    let cp = p - c;
    let d5 = ab.dot(cp);
    let d6 = ac.dot(cp);
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let denom = d2 - d6;
        let w = if denom > 0.0 { d2 / denom } else { 0.0 };
        return a + ac * w;
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let denom = (d4 - d3) + (d5 - d6);
        let w = if denom > 0.0 { (d4 - d3) / denom } else { 0.0 };
        return b + (c - b) * w;
    }
    let sum = va + vb + vc;
    if sum.is_nan() || sum <= 0.0 {
        // Degenerate (zero-area) triangle that fell through: the nearest corner is on it.
        let best = [a, b, c]
            .into_iter()
            .min_by(|x, y| x.distance_squared(p).total_cmp(&y.distance_squared(p)));
        return best.unwrap_or(a);
    }
    let denom = 1.0 / sum;
    let v = vb * denom;
    let w = vc * denom;
    a + ab * v + ac * w
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hits_inside_and_misses_outside() {
        let (a, b, c) = (
            Vec3::new(0.0, 0.0, 5.0),
            Vec3::new(1.0, 0.0, 5.0),
            Vec3::new(0.0, 1.0, 5.0),
        );
        let ray = WatertightRay::new(Vec3::new(0.25, 0.25, 0.0), Vec3::Z);
        let hit = ray.intersect(a, b, c, 0.0, f32::INFINITY).expect("hit");
        assert!((hit.t - 5.0).abs() < 1e-6);
        assert!((hit.u - 0.25).abs() < 1e-6 && (hit.v - 0.25).abs() < 1e-6);
        // Both sides count.
        let back = WatertightRay::new(Vec3::new(0.25, 0.25, 10.0), -Vec3::Z);
        assert!(back.intersect(a, b, c, 0.0, f32::INFINITY).is_some());
        // Range limits.
        assert!(ray.intersect(a, b, c, 0.0, 4.9).is_none());
        assert!(ray.intersect(a, b, c, 5.1, 10.0).is_none());
        let miss = WatertightRay::new(Vec3::new(0.75, 0.75, 0.0), Vec3::Z);
        assert!(miss.intersect(a, b, c, 0.0, f32::INFINITY).is_none());
    }

    #[test]
    fn shared_edge_is_never_missed() {
        // Two triangles sharing the diagonal of a unit square; rays along the diagonal.
        let p = [
            Vec3::new(0.0, 0.0, 3.0),
            Vec3::new(1.0, 0.0, 3.0),
            Vec3::new(1.0, 1.0, 3.0),
            Vec3::new(0.0, 1.0, 3.0),
        ];
        for i in 0..=100 {
            let s = i as f32 / 100.0 * 0.999 + 0.0005;
            let ray = WatertightRay::new(Vec3::new(s, s, 0.0), Vec3::new(0.0, 0.0, 1.0));
            let h1 = ray.intersect(p[0], p[1], p[2], 0.0, 10.0);
            let h2 = ray.intersect(p[0], p[2], p[3], 0.0, 10.0);
            assert!(h1.is_some() || h2.is_some(), "missed at {s}");
        }
    }

    #[test]
    fn closest_point_regions() {
        let (a, b, c) = (Vec3::ZERO, Vec3::X, Vec3::Y);
        assert_eq!(
            closest_point_on_triangle(Vec3::new(-1.0, -1.0, 0.0), a, b, c),
            a
        );
        let inner = closest_point_on_triangle(Vec3::new(0.2, 0.2, 3.0), a, b, c);
        assert!((inner - Vec3::new(0.2, 0.2, 0.0)).length() < 1e-6);
        let on_edge = closest_point_on_triangle(Vec3::new(1.0, 1.0, 0.0), a, b, c);
        assert!((on_edge - Vec3::new(0.5, 0.5, 0.0)).length() < 1e-6);
        let degenerate = closest_point_on_triangle(Vec3::new(2.0, 1.0, 0.0), a, b, b);
        assert!((degenerate - b).length() < 1e-6);
    }

    /// The paper's form: the permutation and shear as a matrix of axis vectors.
    fn matrix_form(dir: Vec3) -> [Vec3; 3] {
        let axis = |k: usize| [Vec3::X, Vec3::Y, Vec3::Z][k];
        let a = dir.abs();
        let kz = if a.x >= a.y && a.x >= a.z {
            0
        } else if a.y >= a.z {
            1
        } else {
            2
        };
        let (mut kx, mut ky) = ((kz + 1) % 3, (kz + 2) % 3);
        if dir[kz] < 0.0 {
            std::mem::swap(&mut kx, &mut ky);
        }
        let (sx, sy, sz) = (dir[kx] / dir[kz], dir[ky] / dir[kz], 1.0 / dir[kz]);
        [
            axis(kx) - axis(kz) * sx,
            axis(ky) - axis(kz) * sy,
            axis(kz) * sz,
        ]
    }

    /// The written-out rows are the matrix form's bit for bit, signed zeros, NaN, infinities and
    /// subnormal directions included, so every hit stays what it was.
    #[test]
    fn rows_equal_the_matrix_form_bit_for_bit() {
        let values = [
            0.0f32,
            -0.0,
            1.0,
            -1.0,
            0.5,
            -0.75,
            1e-30,
            1e-40,
            -1e-40,
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
        ];
        let mut dirs = Vec::new();
        for &x in &values {
            for &y in &values {
                for &z in &values {
                    dirs.push(Vec3::new(x, y, z));
                }
            }
        }
        dirs.extend((0..4096).map(|i| {
            let a = i as f32 * 0.01;
            Vec3::new(a.sin(), (1.7 * a).cos(), (0.3 * a).sin() - 0.2)
        }));
        let bits = |v: Vec3| v.to_array().map(f32::to_bits);
        for d in dirs {
            let shear = RayShear::new(d);
            let want = matrix_form(d);
            for (got, want) in [shear.row_x, shear.row_y, shear.row_z]
                .into_iter()
                .zip(want)
            {
                assert_eq!(bits(got), bits(want), "direction {d:?}");
            }
        }
    }
}
