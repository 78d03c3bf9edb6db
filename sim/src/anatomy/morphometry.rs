//! Per-generation morphometry of grown trees beside the Weibel and Horsfield reference values.
//!
//! Generation is Weibel's (trachea = 0). A branch's diameter is twice its mean radius, its length
//! the arc length of its centerline, and its branching angle the angle between its parent's end
//! direction and its own start direction (the last and first centerline segments).

use std::fmt::Write as _;

use serde::Serialize;

use super::{AirwayTree, Lobe};

/// Weibel (1997; lung volume 4800 cm³), as tabulated by Tu et al., *Computational Fluid and
/// Particle Dynamics in the Human Respiratory System*, Table 3.2: (diameter mm, length mm) for
/// generations 0–6.
pub const WEIBEL: [(f64, f64); 7] = [
    (18.0, 120.0),
    (12.2, 47.6),
    (8.3, 19.0),
    (5.6, 7.6),
    (4.5, 12.7),
    (3.5, 10.7),
    (2.8, 9.0),
];

/// Horsfield (1994; lung volume 3300 cm³), same book, Table 3.3: (diameter mm, length mm,
/// branching angle deg) for generations 0–6; the trachea has no branching angle.
pub const HORSFIELD: [(f64, f64, Option<f64>); 7] = [
    (16.5, 91.0, None),
    (12.0, 38.0, Some(36.0)),
    (8.5, 15.0, Some(35.0)),
    (6.1, 8.3, Some(28.0)),
    (4.4, 9.0, Some(35.0)),
    (3.6, 8.1, Some(39.0)),
    (2.9, 6.6, Some(34.0)),
];

/// Mean and sample standard deviation of some values.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Stat {
    /// Arithmetic mean.
    pub mean: f64,
    /// Sample standard deviation (n − 1 in the denominator; 0 for a single value).
    pub sd: f64,
}

impl Stat {
    /// The statistics of `values`; `None` when there are none.
    pub fn of(values: &[f64]) -> Option<Stat> {
        if values.is_empty() {
            return None;
        }
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let sd = if values.len() > 1 {
            (values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n - 1.0)).sqrt()
        } else {
            0.0
        };
        Some(Stat { mean, sd })
    }
}

/// Weibel's values for one generation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct WeibelValues {
    /// Diameter, mm.
    pub diameter_mm: f64,
    /// Length, mm.
    pub length_mm: f64,
}

/// Horsfield's values for one generation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct HorsfieldValues {
    /// Diameter, mm.
    pub diameter_mm: f64,
    /// Length, mm.
    pub length_mm: f64,
    /// Branching angle, degrees (none for the trachea).
    pub branching_angle_deg: Option<f64>,
}

/// Statistics of one generation.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct GenerationStats {
    /// Weibel generation (trachea = 0).
    pub generation: u32,
    /// Number of branches.
    pub count: usize,
    /// Lumen diameter, mm.
    pub diameter_mm: Stat,
    /// Centerline length, mm.
    pub length_mm: Stat,
    /// Branching angle, degrees; `None` for the trachea.
    pub branching_angle_deg: Option<Stat>,
    /// Weibel's reference values, where tabulated (generations 0–6).
    pub weibel: Option<WeibelValues>,
    /// Horsfield's reference values, where tabulated (generations 0–6).
    pub horsfield: Option<HorsfieldValues>,
}

/// How deep one lobe's airways go.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct LobeDepth {
    /// The lobe.
    pub lobe: Lobe,
    /// Deepest generation reached in the lobe; over several trees, the shallowest tree's value
    /// (the depth every tree reaches).
    pub deepest_generation: u32,
}

/// Morphometry of one tree, or of several pooled (every branch of every tree counted once).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Morphometry {
    /// Number of trees pooled.
    pub trees: usize,
    /// Number of branches, all trees together.
    pub branch_count: usize,
    /// Number of terminal branches, all trees together.
    pub terminal_count: usize,
    /// Deepest generation of any branch.
    pub max_generation: u32,
    /// Depth per lobe, in [`Lobe::ALL`] order.
    pub lobes: Vec<LobeDepth>,
    /// Per generation, from 0 to `max_generation`.
    pub generations: Vec<GenerationStats>,
}

/// The morphometry of one tree.
pub fn morphometry(tree: &AirwayTree) -> Morphometry {
    morphometry_pooled(std::slice::from_ref(tree))
}

/// The morphometry of several trees pooled: what population figures (means over patients) are
/// compared with.
pub fn morphometry_pooled(trees: &[AirwayTree]) -> Morphometry {
    let max_generation = trees
        .iter()
        .flat_map(|t| t.branches.iter().map(|b| b.generation))
        .max()
        .unwrap_or(0);
    let gens = max_generation as usize + 1;
    let mut diameters = vec![Vec::new(); gens];
    let mut lengths = vec![Vec::new(); gens];
    let mut angles = vec![Vec::new(); gens];
    let mut branch_count = 0;
    let mut terminal_count = 0;
    for tree in trees {
        for b in &tree.branches {
            let g = b.generation as usize;
            branch_count += 1;
            terminal_count += usize::from(b.is_terminal());
            diameters[g].push(f64::from(b.mean_radius_mm()) * 2.0);
            lengths[g].push(f64::from(b.length_mm()));
            if let Some(parent) = b.parent.and_then(|p| tree.branch(p)) {
                let angle = parent.end_direction().angle_between(b.start_direction());
                if angle.is_finite() {
                    angles[g].push(f64::from(angle.to_degrees()));
                }
            }
        }
    }
    let lobes = Lobe::ALL
        .iter()
        .map(|&lobe| LobeDepth {
            lobe,
            deepest_generation: trees
                .iter()
                .map(|t| {
                    t.branches
                        .iter()
                        .filter(|b| b.lobe == Some(lobe))
                        .map(|b| b.generation)
                        .max()
                        .unwrap_or(0)
                })
                .min()
                .unwrap_or(0),
        })
        .collect();
    let generations = (0..gens)
        .filter_map(|g| {
            Some(GenerationStats {
                generation: g as u32,
                count: diameters[g].len(),
                diameter_mm: Stat::of(&diameters[g])?,
                length_mm: Stat::of(&lengths[g])?,
                branching_angle_deg: Stat::of(&angles[g]),
                weibel: WEIBEL.get(g).map(|&(d, l)| WeibelValues {
                    diameter_mm: d,
                    length_mm: l,
                }),
                horsfield: HORSFIELD.get(g).map(|&(d, l, a)| HorsfieldValues {
                    diameter_mm: d,
                    length_mm: l,
                    branching_angle_deg: a,
                }),
            })
        })
        .collect();
    Morphometry {
        trees: trees.len(),
        branch_count,
        terminal_count,
        max_generation,
        lobes,
        generations,
    }
}

impl Morphometry {
    /// A readable, aligned table: one row per generation, references beside the measured values.
    pub fn to_table(&self) -> String {
        let mut out = String::new();
        let depth: Vec<String> = self
            .lobes
            .iter()
            .map(|l| format!("{} {}", l.lobe.as_str(), l.deepest_generation))
            .collect();
        // Writing to a String cannot fail.
        let _ = writeln!(
            out,
            "{} tree(s): {} branches, {} terminal, generations 0–{}; deepest per lobe: {}",
            self.trees,
            self.branch_count,
            self.terminal_count,
            self.max_generation,
            depth.join(", ")
        );
        let _ = writeln!(
            out,
            "{:>3} {:>6} | {:>15} {:>6} {:>6} | {:>15} {:>6} {:>6} | {:>13} {:>6}",
            "gen",
            "count",
            "diameter mm",
            "Weib.",
            "Hors.",
            "length mm",
            "Weib.",
            "Hors.",
            "angle deg",
            "Hors."
        );
        let dash = "—";
        let opt = |v: Option<f64>, prec: usize| match v {
            Some(v) => format!("{v:.prec$}"),
            None => dash.to_owned(),
        };
        for g in &self.generations {
            let angle = match g.branching_angle_deg {
                Some(a) => format!("{:5.1} ± {:5.1}", a.mean, a.sd),
                None => dash.to_owned(),
            };
            let _ = writeln!(
                out,
                "{:>3} {:>6} | {:>6.2} ± {:>6.2} {:>6} {:>6} | {:>6.1} ± {:>6.1} {:>6} {:>6} | {:>13} {:>6}",
                g.generation,
                g.count,
                g.diameter_mm.mean,
                g.diameter_mm.sd,
                opt(g.weibel.map(|w| w.diameter_mm), 1),
                opt(g.horsfield.map(|h| h.diameter_mm), 1),
                g.length_mm.mean,
                g.length_mm.sd,
                opt(g.weibel.map(|w| w.length_mm), 1),
                opt(g.horsfield.map(|h| h.length_mm), 1),
                angle,
                opt(g.horsfield.and_then(|h| h.branching_angle_deg), 0),
            );
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use glam::Vec3;

    use super::*;
    use crate::anatomy::{Branch, TreeParams};

    fn branch(id: u32, parent: Option<u32>, generation: u32, points: Vec<Vec3>, r: f32) -> Branch {
        let n = points.len();
        Branch {
            id,
            name: None,
            parent,
            children: Vec::new(),
            generation,
            horsfield_order: 1,
            lobe: None,
            points_mm: points,
            radii_mm: vec![r; n],
        }
    }

    #[test]
    fn hand_built_tree_gives_known_numbers() {
        // A trachea along −z and two daughters at ±30° from it, of radii 2 and 1.
        let a = Vec3::new(30f32.to_radians().sin(), 0.0, -30f32.to_radians().cos());
        let b = Vec3::new(-a.x, 0.0, a.z);
        let mut t = branch(0, None, 0, vec![Vec3::new(0.0, 0.0, 10.0), Vec3::ZERO], 5.0);
        t.children = vec![1, 2];
        let tree = AirwayTree {
            seed: 0,
            params: TreeParams::adult(),
            branches: vec![
                t,
                branch(1, Some(0), 1, vec![Vec3::ZERO, a * 4.0], 2.0),
                branch(2, Some(0), 1, vec![Vec3::ZERO, b * 6.0], 1.0),
            ],
        };
        let m = morphometry(&tree);
        assert_eq!(m.branch_count, 3);
        assert_eq!(m.terminal_count, 2);
        assert_eq!(m.max_generation, 1);
        let g1 = &m.generations[1];
        assert_eq!(g1.count, 2);
        assert!((g1.diameter_mm.mean - 3.0).abs() < 1e-6);
        assert!((g1.diameter_mm.sd - 2f64.sqrt()).abs() < 1e-6);
        assert!((g1.length_mm.mean - 5.0).abs() < 1e-5);
        let angle = g1.branching_angle_deg.expect("daughters have angles");
        assert!((angle.mean - 30.0).abs() < 1e-3, "{angle:?}");
        assert!(m.generations[0].branching_angle_deg.is_none());
        assert_eq!(g1.weibel.map(|w| w.diameter_mm), Some(12.2));
        let table = m.to_table();
        assert!(table.contains("diameter mm"), "{table}");
        assert_eq!(table.lines().count(), 4, "{table}");
    }

    #[test]
    fn serialises_to_json() {
        let m = Morphometry {
            trees: 1,
            branch_count: 0,
            terminal_count: 0,
            max_generation: 0,
            lobes: Vec::new(),
            generations: Vec::new(),
        };
        let json = serde_json::to_string(&m).expect("serialisable");
        assert!(json.contains("\"branch_count\":0"), "{json}");
    }
}
