//! Gently curved branch centerlines: circular arcs sampled as short polylines, with tapering radii.
//!
//! A branch is an arc of length `L` that turns by a small total angle in one plane. Its first
//! polyline segment points exactly along the requested heading, so the branching angle measured
//! between polylines (parent's last segment, child's first segment) is the angle the growth rules
//! asked for, not that angle blurred by the sampling.

use glam::{Quat, Vec3};

/// Relative radius change from the start to the end of a branch: a slight taper, symmetric about
/// the nominal radius so that the mean radius along the branch equals the nominal one.
pub const TAPER: f32 = 0.08;

/// How a branch centerline bends.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bend {
    /// Unit direction, perpendicular to the heading, the arc turns towards.
    pub toward: Vec3,
    /// Total turn from start to end, radians.
    pub turn_rad: f32,
}

impl Bend {
    /// The bend whose arc deviates from its chord by `amplitude` × length at most (the sagitta):
    /// for small turns the sagitta is `L · turn / 8`.
    pub fn from_amplitude(toward: Vec3, amplitude: f32) -> Bend {
        Bend {
            toward,
            turn_rad: 8.0 * amplitude,
        }
    }
}

/// Number of polyline points for a branch: a handful for short branches, ten at most.
pub fn point_count(length_mm: f32, diameter_mm: f32) -> usize {
    let per_diameter = if diameter_mm > 0.0 {
        length_mm / diameter_mm
    } else {
        0.0
    };
    // Finite and non-negative by construction; the cast saturates anyway.
    (per_diameter.round() as usize + 4).clamp(4, 10)
}

/// Samples an arc leaving `start` whose first polyline segment points along `heading`.
///
/// `heading` must be a unit vector; `bend.toward` is made perpendicular to it here. The first
/// returned point is `start` exactly, so a child built from its parent's last point meets it.
pub fn arc(start: Vec3, heading: Vec3, bend: Bend, length_mm: f32, count: usize) -> Vec<Vec3> {
    let count = count.max(2);
    let side = (bend.toward - heading * bend.toward.dot(heading)).normalize_or_zero();
    let turn = if side == Vec3::ZERO {
        0.0
    } else {
        bend.turn_rad
    };
    let mut points: Vec<Vec3> = (0..count)
        .map(|i| {
            let s = length_mm * i as f32 / (count - 1) as f32;
            if turn.abs() < 1e-5 {
                heading * s
            } else {
                // Arc of radius R = L / turn: x along the heading, y towards the side.
                let radius = length_mm / turn;
                let phi = turn * s / length_mm;
                heading * (radius * phi.sin()) + side * (radius * (1.0 - phi.cos()))
            }
        })
        .collect();
    // Rotate about the start so that the first segment lies exactly along the heading.
    let first = points[1].normalize_or_zero();
    let align = if first == Vec3::ZERO {
        Quat::IDENTITY
    } else {
        Quat::from_rotation_arc(first, heading)
    };
    for p in points.iter_mut() {
        *p = start + align * *p;
    }
    points[0] = start;
    points
}

/// Radii along a polyline of `count` points with mean `radius_mm` and the [`TAPER`] above.
pub fn tapered_radii(radius_mm: f32, count: usize) -> Vec<f32> {
    let count = count.max(2);
    (0..count)
        .map(|i| {
            let t = i as f32 / (count - 1) as f32;
            radius_mm * (1.0 + TAPER * (0.5 - t))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arc_starts_on_heading_and_keeps_its_length() {
        let heading = Vec3::new(0.3, -0.2, 0.9).normalize();
        let start = Vec3::new(1.0, 2.0, 3.0);
        let bend = Bend::from_amplitude(Vec3::X, 0.04);
        let pts = arc(start, heading, bend, 20.0, 8);
        assert_eq!(pts[0], start);
        let first = (pts[1] - pts[0]).normalize();
        assert!(
            first.angle_between(heading) < 1e-4,
            "first segment off heading"
        );
        let length: f32 = pts.windows(2).map(|w| w[0].distance(w[1])).sum();
        assert!((length - 20.0).abs() < 0.1, "polyline length {length}");
        // The arc bends: the last segment has turned by about 8 × amplitude × (1 − 1/7).
        let last = (pts[7] - pts[6]).normalize();
        let turned = first.angle_between(last);
        assert!((turned - 0.32 * 6.0 / 7.0).abs() < 0.01, "turned {turned}");
    }

    #[test]
    fn straight_when_unbent_and_radii_average_to_nominal() {
        let pts = arc(
            Vec3::ZERO,
            Vec3::Z,
            Bend::from_amplitude(Vec3::X, 0.0),
            10.0,
            5,
        );
        assert!(pts[4].distance(Vec3::new(0.0, 0.0, 10.0)) < 1e-5);
        let radii = tapered_radii(2.0, 7);
        let mean = radii.iter().sum::<f32>() / 7.0;
        assert!((mean - 2.0).abs() < 1e-5);
        assert!(radii[0] > radii[6]);
    }

    #[test]
    fn point_counts_stay_between_four_and_ten() {
        assert_eq!(point_count(115.0, 17.0), 10);
        assert_eq!(point_count(6.0, 2.0), 7);
        assert_eq!(point_count(0.5, 2.0), 4);
        assert_eq!(point_count(1.0, 0.0), 4);
    }
}
