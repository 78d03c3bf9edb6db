//! Clearance between airways: a uniform grid of capsules (centerline segments with a radius) so
//! that a new branch can be checked against every branch already grown near it.
//!
//! Only yes/no questions are asked of the grid, so the order in which it stores or visits
//! capsules never reaches an output.

use std::collections::BTreeMap;

use glam::Vec3;

use super::BranchId;

/// Least distance between two lumens, as a fraction of the thinner one's radius: room for two
/// airway walls (each about a tenth to a fifth of the diameter thick), and enough that a smooth
/// union of the lumen surfaces at a nearby carina does not bridge them into a loop.
pub const WALL_GAP: f32 = 0.5;

/// A centerline segment swept by a sphere.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Capsule {
    a: Vec3,
    b: Vec3,
    radius_mm: f32,
    branch: BranchId,
}

/// Capsules bucketed in cubic cells of a fixed size.
#[derive(Clone, Debug)]
pub struct ClearanceGrid {
    cell_mm: f32,
    capsules: Vec<Capsule>,
    cells: BTreeMap<(i32, i32, i32), Vec<u32>>,
}

impl ClearanceGrid {
    /// An empty grid with cubic cells of `cell_mm` (a few branch diameters is a good size).
    pub fn new(cell_mm: f32) -> ClearanceGrid {
        ClearanceGrid {
            cell_mm: cell_mm.max(1e-3),
            capsules: Vec::new(),
            cells: BTreeMap::new(),
        }
    }

    fn cell_range(&self, a: Vec3, b: Vec3, radius_mm: f32) -> ([i32; 3], [i32; 3]) {
        let lo = a.min(b) - Vec3::splat(radius_mm);
        let hi = a.max(b) + Vec3::splat(radius_mm);
        // Positions are bounded by the patient's size, far inside i32's range.
        let cell = |v: f32| (v / self.cell_mm).floor() as i32;
        (
            [cell(lo.x), cell(lo.y), cell(lo.z)],
            [cell(hi.x), cell(hi.y), cell(hi.z)],
        )
    }

    /// Adds every segment of a branch's centerline, each with the larger radius of its ends.
    pub fn insert_branch(&mut self, branch: BranchId, points_mm: &[Vec3], radii_mm: &[f32]) {
        for (i, w) in points_mm.windows(2).enumerate() {
            let r0 = radii_mm.get(i).copied().unwrap_or(0.0);
            let r1 = radii_mm.get(i + 1).copied().unwrap_or(r0);
            let capsule = Capsule {
                a: w[0],
                b: w[1],
                radius_mm: r0.max(r1),
                branch,
            };
            let index = self.capsules.len() as u32;
            self.capsules.push(capsule);
            let (lo, hi) = self.cell_range(capsule.a, capsule.b, capsule.radius_mm);
            for x in lo[0]..=hi[0] {
                for y in lo[1]..=hi[1] {
                    for z in lo[2]..=hi[2] {
                        self.cells.entry((x, y, z)).or_default().push(index);
                    }
                }
            }
        }
    }

    /// Whether the capsule `a`–`b` of `radius_mm` stays clear of every stored capsule whose
    /// branch is not in `ignore`: the lumens keep [`WALL_GAP`] × the thinner radius apart.
    pub fn is_clear(&self, a: Vec3, b: Vec3, radius_mm: f32, ignore: &[BranchId]) -> bool {
        // The gap is at most WALL_GAP × this capsule's radius, so widening the query by it finds
        // every capsule that could be too close.
        let (lo, hi) = self.cell_range(a, b, radius_mm * (1.0 + WALL_GAP));
        for x in lo[0]..=hi[0] {
            for y in lo[1]..=hi[1] {
                for z in lo[2]..=hi[2] {
                    let Some(list) = self.cells.get(&(x, y, z)) else {
                        continue;
                    };
                    for &i in list {
                        let Some(c) = self.capsules.get(i as usize) else {
                            continue;
                        };
                        if ignore.contains(&c.branch) {
                            continue;
                        }
                        let gap = WALL_GAP * radius_mm.min(c.radius_mm);
                        if segment_distance(a, b, c.a, c.b) < radius_mm + c.radius_mm + gap {
                            return false;
                        }
                    }
                }
            }
        }
        true
    }
}

/// Shortest distance between segments `p1`–`q1` and `p2`–`q2` (Ericson, *Real-Time Collision
/// Detection*, 5.1.9).
pub fn segment_distance(p1: Vec3, q1: Vec3, p2: Vec3, q2: Vec3) -> f32 {
    let d1 = q1 - p1;
    let d2 = q2 - p2;
    let r = p1 - p2;
    let a = d1.length_squared();
    let e = d2.length_squared();
    let f = d2.dot(r);
    const EPS: f32 = 1e-12;
    let (s, t) = if a <= EPS && e <= EPS {
        (0.0, 0.0)
    } else if a <= EPS {
        (0.0, (f / e).clamp(0.0, 1.0))
    } else {
        let c = d1.dot(r);
        if e <= EPS {
            ((-c / a).clamp(0.0, 1.0), 0.0)
        } else {
            let b = d1.dot(d2);
            let denom = a * e - b * b;
            let mut s = if denom > EPS {
                ((b * f - c * e) / denom).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let mut t = (b * s + f) / e;
            if t < 0.0 {
                t = 0.0;
                s = (-c / a).clamp(0.0, 1.0);
            } else if t > 1.0 {
                t = 1.0;
                s = ((b - c) / a).clamp(0.0, 1.0);
            }
            (s, t)
        }
    };
    (p1 + d1 * s).distance(p2 + d2 * t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segment_distance_cases() {
        // Crossing at right angles, 2 apart.
        let d = segment_distance(
            Vec3::new(-1.0, 0.0, 0.0),
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(0.0, -1.0, 2.0),
            Vec3::new(0.0, 1.0, 2.0),
        );
        assert!((d - 2.0).abs() < 1e-6);
        // Parallel, offset along the axis: end to end.
        let d = segment_distance(
            Vec3::ZERO,
            Vec3::X,
            Vec3::new(3.0, 0.0, 0.0),
            Vec3::new(4.0, 0.0, 0.0),
        );
        assert!((d - 2.0).abs() < 1e-6);
        // A point against a segment.
        let d = segment_distance(
            Vec3::new(0.5, 1.0, 0.0),
            Vec3::new(0.5, 1.0, 0.0),
            Vec3::ZERO,
            Vec3::X,
        );
        assert!((d - 1.0).abs() < 1e-6);
    }

    #[test]
    fn grid_finds_touching_branches_and_ignores_listed_ones() {
        let mut grid = ClearanceGrid::new(5.0);
        grid.insert_branch(0, &[Vec3::ZERO, Vec3::new(0.0, 0.0, 20.0)], &[2.0, 2.0]);
        // A branch 3 mm away with radius 0.5 is clear (2 + 0.5 + 0.25 < 3); with radius 0.8 the
        // lumens do not touch but leave too thin a wall (2 + 0.8 + 0.4 > 3); with 1.5 they touch.
        let a = Vec3::new(3.0, -5.0, 10.0);
        let b = Vec3::new(3.0, 5.0, 10.0);
        assert!(grid.is_clear(a, b, 0.5, &[]));
        assert!(!grid.is_clear(a, b, 0.8, &[]));
        assert!(!grid.is_clear(a, b, 1.5, &[]));
        assert!(grid.is_clear(a, b, 1.5, &[0]));
        // Far away: no cell in common at all.
        assert!(grid.is_clear(Vec3::splat(100.0), Vec3::splat(110.0), 3.0, &[]));
    }
}
