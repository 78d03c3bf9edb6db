//! The central-airway template: trachea to the Boyden segmental bronchi, with per-patient
//! variation and the common branching variants.
//!
//! Headings are REFERENCE.md's "Geometry starting points" (LPS, the initial heading of each
//! bronchus at its origin); lengths and diameters sit inside its "Central airways" ranges and
//! were tuned so that the grown population matches the Weibel/Horsfield per-generation means
//! (see `grow`'s tests). Unnamed trunks (the stems shared by two segments in a bifurcating
//! variant, the basal trunks) take their diameter from their daughters by Murray's law with the
//! tree's diameter exponent and their heading from the daughters' flow-weighted mean.
//!
//! Variants, each drawn per patient with probability `trifurcation_probability`:
//! - right upper lobe: RUL trifurcates into RB1, RB2, RB3; otherwise it bifurcates into one
//!   segment and a trunk carrying the other two (apical–posterior, apical–anterior or
//!   posterior–anterior pairing, equally likely: Boyden's bifurcated types);
//! - bronchus intermedius: RIB trifurcates into RML, RB6 and RLL (the superior segment arises
//!   at the level of the middle lobe); otherwise RB6 arises from RLL;
//! - left lower basal trunk: trifurcates into LB7+8, LB9, LB10; otherwise into LB7+8 and a
//!   trunk carrying LB9 and LB10;
//! - left upper division: each of its segments LB1+2 and LB3 trifurcates into subsegments
//!   a, b, c (both have three subsegments in the Japanese nomenclature); otherwise they
//!   bifurcate like every other segment. The division itself always gives LB1+2 and LB3: the
//!   names this model carries are the bifurcated pattern.
//!
//! Per-patient variation (`variation`, `heading_variation_deg`): every length is scaled by
//! `1 + variation·z`, every heading turned by `heading_variation_deg·z` about a random axis,
//! and the main bronchi's angles from the trachea shift by `heading_variation_deg·z` (z a
//! standard normal clipped to ±2.5). Diameters vary in a zero-sum way among siblings: calibre
//! moves between the daughters of one branch point (one lobe larger, its neighbour smaller),
//! so every branch differs between patients while the population mean of each generation stays
//! at its literature value. Only the trachea varies freely.

use glam::{Quat, Vec3};
use rand::Rng;

use super::hosts::clipped_normal;
use super::{Lobe, TreeParams};
use crate::seed;

/// How a template bronchus's initial heading is given.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Heading {
    /// A unit direction in the world (LPS) frame.
    World(Vec3),
    /// At `angle_rad` from the parent's end direction, turned towards `toward` (LPS): how the
    /// main bronchi are set from the carina angles.
    FromParent {
        /// Angle from the parent's axis, radians.
        angle_rad: f32,
        /// The direction the branch leans towards (only its part across the parent's axis counts).
        toward: Vec3,
    },
}

/// A template bronchus's diameter.
#[derive(Clone, Copy, Debug)]
enum Diameter {
    /// Mean lumen diameter, mm before scale.
    Mm(f32),
    /// `TreeParams::trachea_diameter_mm`.
    TracheaParam,
    /// From the daughters by Murray's law with the tree's diameter exponent (unnamed trunks, and
    /// RLL, whose extent depends on the variant).
    Murray,
}

/// One template entry.
#[derive(Clone, Copy, Debug)]
struct Spec {
    /// Anatomical name, or `None` for an unnamed trunk.
    name: Option<&'static str>,
    /// Lobe supplied.
    lobe: Option<Lobe>,
    /// Initial heading (LPS, need not be unit length); `None` = the daughters' flow-weighted
    /// mean heading (unnamed trunks).
    heading: Option<[f32; 3]>,
    /// Length, mm before scale; `None` = `TreeParams::trachea_length_mm` (the trachea).
    length_mm: Option<f32>,
    /// Mean lumen diameter.
    diameter: Diameter,
}

const fn named(
    name: &'static str,
    lobe: Option<Lobe>,
    heading: [f32; 3],
    length_mm: f32,
    diameter: Diameter,
) -> Spec {
    Spec {
        name: Some(name),
        lobe,
        heading: Some(heading),
        length_mm: Some(length_mm),
        diameter,
    }
}

const fn trunk(lobe: Lobe, length_mm: f32) -> Spec {
    Spec {
        name: None,
        lobe: Some(lobe),
        heading: None,
        length_mm: Some(length_mm),
        diameter: Diameter::Murray,
    }
}

// Indices into SPECS; each entry's index also seeds its own variation stream, so a variant
// that adds or drops a trunk never shifts the numbers drawn for any other bronchus.
const TRACHEA: usize = 0;
const RMB: usize = 1;
const LMB: usize = 2;
const RUL: usize = 3;
const RIB: usize = 4;
const RB1: usize = 5;
const RB2: usize = 6;
const RB3: usize = 7;
const RUL_TRUNK: usize = 8;
const RML: usize = 9;
const RB4: usize = 10;
const RB5: usize = 11;
const RLL: usize = 12;
const RB6: usize = 13;
const R_BASAL: usize = 14;
const RB7: usize = 15;
const R_BASAL_8_10: usize = 16;
const RB8: usize = 17;
const R_BASAL_9_10: usize = 18;
const RB9: usize = 19;
const RB10: usize = 20;
const LUL: usize = 21;
const LUL_UD: usize = 22;
const LINGULA: usize = 23;
const LB1_2: usize = 24;
const LB3: usize = 25;
const LB4: usize = 26;
const LB5: usize = 27;
const LLL: usize = 28;
const LB6: usize = 29;
const L_BASAL: usize = 30;
const LB7_8: usize = 31;
const L_BASAL_9_10: usize = 32;
const LB9: usize = 33;
const LB10: usize = 34;

use Lobe::{LLL as L_LL, LUL as L_UL, RLL as R_LL, RML as R_ML, RUL as R_UL};

/// The template. The trachea takes its length and diameter from `TreeParams`, and the main
/// bronchi their angles from the trachea (the headings here only say which way they lean).
const SPECS: [Spec; 35] = [
    Spec {
        name: Some("Trachea"),
        lobe: None,
        heading: Some([0.0, 0.15, -1.0]),
        length_mm: None,
        diameter: Diameter::TracheaParam,
    },
    // Main bronchi: RMB steeper, shorter, wider; LMB passes under the aortic arch. Lengths:
    // RMB to the RUL take-off ≈ 11 mm (0–29), LMB ≈ 50 mm. Diameters: LMB 12.4 ± 1.5 (men) /
    // 10.7 ± 1.0 (women); RMB wider.
    named("RMB", None, [-0.45, 0.05, -0.9], 16.0, Diameter::Mm(13.4)),
    named("LMB", None, [0.7, 0.1, -0.7], 46.0, Diameter::Mm(10.8)),
    named(
        "RUL",
        Some(R_UL),
        [-1.0, 0.1, 0.05],
        12.0,
        Diameter::Mm(7.8),
    ),
    // Bronchus intermedius ≈ 25 mm long, ≈ 10 mm wide; supplies two lobes, so no lobe.
    named("RIB", None, [-0.2, 0.1, -1.0], 25.0, Diameter::Mm(9.8)),
    named(
        "RB1",
        Some(R_UL),
        [-0.35, 0.0, 0.95],
        12.0,
        Diameter::Mm(4.8),
    ),
    named("RB2", Some(R_UL), [-0.5, 0.8, 0.3], 12.0, Diameter::Mm(4.8)),
    named(
        "RB3",
        Some(R_UL),
        [-0.55, -0.8, 0.0],
        12.0,
        Diameter::Mm(5.0),
    ),
    trunk(R_UL, 8.0),
    named(
        "RML",
        Some(R_ML),
        [-0.35, -0.75, -0.6],
        14.0,
        Diameter::Mm(5.6),
    ),
    named(
        "RB4",
        Some(R_ML),
        [-0.8, -0.5, -0.3],
        10.0,
        Diameter::Mm(4.1),
    ),
    named(
        "RB5",
        Some(R_ML),
        [-0.2, -0.9, -0.4],
        10.0,
        Diameter::Mm(3.9),
    ),
    // The lower lobe bronchus: to the RB6 take-off, or (RIB trifurcation) the basal stem.
    named("RLL", Some(R_LL), [-0.2, 0.3, -1.0], 10.0, Diameter::Murray),
    named(
        "RB6",
        Some(R_LL),
        [-0.2, 1.0, -0.1],
        10.0,
        Diameter::Mm(5.2),
    ),
    trunk(R_LL, 10.0),
    named("RB7", Some(R_LL), [0.1, 0.0, -1.0], 10.0, Diameter::Mm(4.2)),
    trunk(R_LL, 8.0),
    named(
        "RB8",
        Some(R_LL),
        [-0.3, -0.6, -0.8],
        12.0,
        Diameter::Mm(4.6),
    ),
    trunk(R_LL, 8.0),
    named(
        "RB9",
        Some(R_LL),
        [-0.7, 0.2, -0.7],
        12.0,
        Diameter::Mm(4.6),
    ),
    named(
        "RB10",
        Some(R_LL),
        [-0.3, 0.6, -0.75],
        12.0,
        Diameter::Mm(4.8),
    ),
    named(
        "LUL",
        Some(L_UL),
        [0.8, -0.45, 0.1],
        12.0,
        Diameter::Mm(8.4),
    ),
    named(
        "LUL-UD",
        Some(L_UL),
        [0.45, -0.35, 0.5],
        10.0,
        Diameter::Mm(6.8),
    ),
    named(
        "Lingula",
        Some(L_UL),
        [0.45, -0.7, -0.55],
        14.0,
        Diameter::Mm(5.4),
    ),
    named(
        "LB1+2",
        Some(L_UL),
        [0.3, 0.4, 0.9],
        12.0,
        Diameter::Mm(4.8),
    ),
    named("LB3", Some(L_UL), [0.4, -0.9, 0.1], 12.0, Diameter::Mm(4.6)),
    named(
        "LB4",
        Some(L_UL),
        [0.7, -0.6, -0.3],
        10.0,
        Diameter::Mm(3.8),
    ),
    named(
        "LB5",
        Some(L_UL),
        [0.4, -0.7, -0.6],
        10.0,
        Diameter::Mm(3.8),
    ),
    named("LLL", Some(L_LL), [0.2, 0.3, -1.0], 14.0, Diameter::Mm(7.6)),
    named("LB6", Some(L_LL), [0.2, 1.0, -0.1], 10.0, Diameter::Mm(5.0)),
    trunk(L_LL, 12.0),
    named(
        "LB7+8",
        Some(L_LL),
        [0.2, -0.6, -0.8],
        12.0,
        Diameter::Mm(4.8),
    ),
    trunk(L_LL, 8.0),
    named("LB9", Some(L_LL), [0.7, 0.2, -0.7], 12.0, Diameter::Mm(4.4)),
    named(
        "LB10",
        Some(L_LL),
        [0.3, 0.6, -0.75],
        12.0,
        Diameter::Mm(4.6),
    ),
];

/// The Boyden segmental bronchi: where distal growth starts.
const SEGMENTAL: [usize; 18] = [
    RB1, RB2, RB3, RB4, RB5, RB6, RB7, RB8, RB9, RB10, LB1_2, LB3, LB4, LB5, LB6, LB7_8, LB9, LB10,
];

/// Every name the central template gives (trachea, main, lobar, division and Boyden segmental
/// bronchi), each appearing exactly once in every grown tree.
pub const NAMES: [&str; 29] = [
    "Trachea", "RMB", "LMB", "RUL", "RIB", "RML", "RLL", "LUL", "LUL-UD", "Lingula", "LLL", "RB1",
    "RB2", "RB3", "RB4", "RB5", "RB6", "RB7", "RB8", "RB9", "RB10", "LB1+2", "LB3", "LB4", "LB5",
    "LB6", "LB7+8", "LB9", "LB10",
];

/// One central bronchus of a patient, ready to be laid out: parents precede children.
#[derive(Clone, Debug, PartialEq)]
pub struct CentralBranch {
    /// Anatomical name, `None` for an unnamed trunk.
    pub name: Option<&'static str>,
    /// Index of the parent in the central list.
    pub parent: Option<usize>,
    /// Lobe supplied.
    pub lobe: Option<Lobe>,
    /// Initial heading.
    pub heading: Heading,
    /// Length, mm (scaled and varied).
    pub length_mm: f32,
    /// Mean lumen diameter, mm (scaled and varied).
    pub diameter_mm: f32,
    /// Whether this is a Boyden segmental bronchus, where distal growth starts.
    pub segmental: bool,
    /// Whether its first distal split is a trifurcation into subsegments a, b, c.
    pub trifurcate_subsegments: bool,
    /// Template index (seeds this bronchus's own streams).
    pub spec: usize,
}

/// Which variant each variable site takes for one patient.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Variants {
    /// RUL → RB1, RB2, RB3 at once.
    pub rul_trifurcation: bool,
    /// In the bifurcated RUL, the segment that arises alone (0 = RB1, 1 = RB2, 2 = RB3).
    pub rul_lone_segment: u8,
    /// RIB → RML, RB6, RLL at once.
    pub rib_trifurcation: bool,
    /// Left basal trunk → LB7+8, LB9, LB10 at once.
    pub left_basal_trifurcation: bool,
    /// LB1+2 → a, b, c.
    pub lb1_2_trifurcation: bool,
    /// LB3 → a, b, c.
    pub lb3_trifurcation: bool,
}

impl Variants {
    /// Draws the variants of the patient grown from `seed`.
    pub fn draw(p: f32, seed: u64) -> Variants {
        let mut rng = seed::stream(seed, "anatomy.variants", 0);
        let mut coin = || rng.random::<f32>() < p;
        let rul_trifurcation = coin();
        let rib_trifurcation = coin();
        let left_basal_trifurcation = coin();
        let lb1_2_trifurcation = coin();
        let lb3_trifurcation = coin();
        let rul_lone_segment = rng.random_range(0..3u8);
        Variants {
            rul_trifurcation,
            rul_lone_segment,
            rib_trifurcation,
            left_basal_trifurcation,
            lb1_2_trifurcation,
            lb3_trifurcation,
        }
    }
}

/// Builds the topology: (spec index, parent position) in parents-first order.
fn topology(v: &Variants) -> Vec<(usize, Option<usize>)> {
    let mut list: Vec<(usize, Option<usize>)> = Vec::with_capacity(40);
    fn add(list: &mut Vec<(usize, Option<usize>)>, spec: usize, parent: Option<usize>) -> usize {
        list.push((spec, parent));
        list.len() - 1
    }
    let trachea = add(&mut list, TRACHEA, None);
    let rmb = add(&mut list, RMB, Some(trachea));
    let lmb = add(&mut list, LMB, Some(trachea));
    let rul = add(&mut list, RUL, Some(rmb));
    let rib = add(&mut list, RIB, Some(rmb));
    let segments = [RB1, RB2, RB3];
    if v.rul_trifurcation {
        for s in segments {
            add(&mut list, s, Some(rul));
        }
    } else {
        let lone = segments[usize::from(v.rul_lone_segment.min(2))];
        let pair: Vec<usize> = segments.into_iter().filter(|s| *s != lone).collect();
        // Children in Boyden order of their lowest segment number.
        let trunk_first = pair.first().is_some_and(|p| *p < lone);
        if !trunk_first {
            add(&mut list, lone, Some(rul));
        }
        let t = add(&mut list, RUL_TRUNK, Some(rul));
        if trunk_first {
            add(&mut list, lone, Some(rul));
        }
        for s in pair {
            add(&mut list, s, Some(t));
        }
    }
    let rml = add(&mut list, RML, Some(rib));
    let basal_parent = if v.rib_trifurcation {
        add(&mut list, RB6, Some(rib));
        add(&mut list, RLL, Some(rib))
    } else {
        let rll = add(&mut list, RLL, Some(rib));
        add(&mut list, RB6, Some(rll));
        add(&mut list, R_BASAL, Some(rll))
    };
    add(&mut list, RB4, Some(rml));
    add(&mut list, RB5, Some(rml));
    add(&mut list, RB7, Some(basal_parent));
    let t8 = add(&mut list, R_BASAL_8_10, Some(basal_parent));
    add(&mut list, RB8, Some(t8));
    let t9 = add(&mut list, R_BASAL_9_10, Some(t8));
    add(&mut list, RB9, Some(t9));
    add(&mut list, RB10, Some(t9));

    let lul = add(&mut list, LUL, Some(lmb));
    let lll = add(&mut list, LLL, Some(lmb));
    let ud = add(&mut list, LUL_UD, Some(lul));
    let lingula = add(&mut list, LINGULA, Some(lul));
    add(&mut list, LB1_2, Some(ud));
    add(&mut list, LB3, Some(ud));
    add(&mut list, LB4, Some(lingula));
    add(&mut list, LB5, Some(lingula));
    add(&mut list, LB6, Some(lll));
    let basal = add(&mut list, L_BASAL, Some(lll));
    add(&mut list, LB7_8, Some(basal));
    if v.left_basal_trifurcation {
        add(&mut list, LB9, Some(basal));
        add(&mut list, LB10, Some(basal));
    } else {
        let t = add(&mut list, L_BASAL_9_10, Some(basal));
        add(&mut list, LB9, Some(t));
        add(&mut list, LB10, Some(t));
    }
    list
}

/// Turns `dir` by `angle_rad` about a random axis perpendicular to it.
fn jitter_direction(dir: Vec3, angle_rad: f32, rng: &mut impl Rng) -> Vec3 {
    let (e1, e2) = dir.any_orthonormal_pair();
    let phi = rng.random::<f32>() * std::f32::consts::TAU;
    let axis = e1 * phi.cos() + e2 * phi.sin();
    (Quat::from_axis_angle(axis, angle_rad) * dir).normalize_or_zero()
}

/// The central airways of the patient grown from `params` (already validated) and `seed`.
pub fn central_airways(params: &TreeParams, seed: u64) -> Vec<CentralBranch> {
    let variants = Variants::draw(params.trifurcation_probability, seed);
    let topo = topology(&variants);
    let n_exp = params.diameter_exponent;
    let s = params.scale;
    let v = params.variation;
    let heading_sd = params.heading_variation_deg.to_radians();

    // Template diameters: leaves of the central tree first (reverse order), trunks by Murray.
    let mut diameter = vec![0.0f32; topo.len()];
    for i in (0..topo.len()).rev() {
        let (spec, _) = topo[i];
        diameter[i] = match SPECS[spec].diameter {
            Diameter::Mm(d) => d * s,
            Diameter::TracheaParam => params.trachea_diameter_mm * s,
            Diameter::Murray => {
                let sum: f32 = topo
                    .iter()
                    .enumerate()
                    .filter(|(_, (_, parent))| *parent == Some(i))
                    .map(|(c, _)| diameter[c].powf(n_exp))
                    .sum();
                sum.powf(1.0 / n_exp)
            }
        };
    }
    // Trunk headings: flow-weighted (d^n) mean of the daughters' headings, computed bottom-up.
    let mut world_heading = vec![Vec3::ZERO; topo.len()];
    for i in (0..topo.len()).rev() {
        let (spec, _) = topo[i];
        world_heading[i] = if let Some(h) = SPECS[spec].heading {
            Vec3::from(h).normalize_or_zero()
        } else {
            topo.iter()
                .enumerate()
                .filter(|(_, (_, parent))| *parent == Some(i))
                .map(|(c, _)| world_heading[c] * diameter[c].powf(n_exp))
                .sum::<Vec3>()
                .normalize_or_zero()
        };
    }

    // Per-patient draws, one stream per template entry.
    let mut length_z = vec![0.0f32; topo.len()];
    let mut diameter_z = vec![0.0f32; topo.len()];
    let mut headings = Vec::with_capacity(topo.len());
    for (i, (spec, _)) in topo.iter().enumerate() {
        let mut rng = seed::stream(seed, "anatomy.template", *spec as u64);
        length_z[i] = clipped_normal(&mut rng);
        diameter_z[i] = clipped_normal(&mut rng);
        let heading_z = clipped_normal(&mut rng);
        let heading = match *spec {
            RMB => Heading::FromParent {
                angle_rad: (params.rmb_angle_deg.to_radians() + heading_sd * heading_z).max(0.0),
                toward: world_heading[i],
            },
            LMB => Heading::FromParent {
                angle_rad: (params.lmb_angle_deg.to_radians() + heading_sd * heading_z).max(0.0),
                toward: world_heading[i],
            },
            _ => Heading::World(jitter_direction(
                world_heading[i],
                heading_sd * heading_z,
                &mut rng,
            )),
        };
        headings.push(heading);
    }

    // Zero-sum diameter variation among siblings (see the module docs); the trachea alone varies
    // freely.
    let mut varied = diameter.clone();
    varied[0] = diameter[0] * (1.0 + v * diameter_z[0]);
    for parent in 0..topo.len() {
        let kids: Vec<usize> = (0..topo.len())
            .filter(|c| topo[*c].1 == Some(parent))
            .collect();
        let total: f32 = kids.iter().map(|c| diameter[*c]).sum();
        if kids.is_empty() || total <= 0.0 {
            continue;
        }
        let mean_shift: f32 = kids
            .iter()
            .map(|c| diameter[*c] * v * diameter_z[*c])
            .sum::<f32>()
            / total;
        for c in kids {
            // The clamp only binds at extreme draws with the largest allowed variation.
            varied[c] = diameter[c] * (1.0 + v * diameter_z[c] - mean_shift).clamp(0.4, 1.6);
        }
    }

    topo.iter()
        .enumerate()
        .map(|(i, (spec, parent))| {
            let base_length = SPECS[*spec].length_mm.unwrap_or(params.trachea_length_mm);
            CentralBranch {
                name: SPECS[*spec].name,
                parent: *parent,
                lobe: SPECS[*spec].lobe,
                heading: headings[i],
                length_mm: base_length * s * (1.0 + v * length_z[i]),
                diameter_mm: varied[i],
                segmental: SEGMENTAL.contains(spec),
                trifurcate_subsegments: (*spec == LB1_2 && variants.lb1_2_trifurcation)
                    || (*spec == LB3 && variants.lb3_trifurcation),
                spec: *spec,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_name_once_in_every_variant() {
        for bits in 0..96u32 {
            let v = Variants {
                rul_trifurcation: bits & 1 != 0,
                rib_trifurcation: bits & 2 != 0,
                left_basal_trifurcation: bits & 4 != 0,
                lb1_2_trifurcation: bits & 8 != 0,
                lb3_trifurcation: bits & 16 != 0,
                rul_lone_segment: (bits / 32) as u8,
            };
            let topo = topology(&v);
            for name in NAMES {
                let count = topo
                    .iter()
                    .filter(|(s, _)| SPECS[*s].name == Some(name))
                    .count();
                assert_eq!(count, 1, "{name} in {v:?}");
            }
            for (i, (_, parent)) in topo.iter().enumerate() {
                if let Some(p) = parent {
                    assert!(*p < i, "parent after child in {v:?}");
                }
            }
            // Every branch that is not segmental has children (no dead-end trunks).
            for (i, (spec, _)) in topo.iter().enumerate() {
                let has_kids = topo.iter().any(|(_, p)| *p == Some(i));
                assert_eq!(
                    has_kids,
                    !SEGMENTAL.contains(spec),
                    "{:?}",
                    SPECS[*spec].name
                );
            }
        }
    }

    #[test]
    fn sibling_diameters_keep_their_sum() {
        let mut params = TreeParams::adult();
        let base = {
            params.variation = 0.0;
            central_airways(&params, 5)
        };
        params.variation = 0.2;
        let varied = central_airways(&params, 5);
        assert_eq!(base.len(), varied.len());
        let sum = |list: &[CentralBranch], parent: usize| -> f32 {
            list.iter()
                .filter(|b| b.parent == Some(parent))
                .map(|b| b.diameter_mm)
                .sum()
        };
        let mut moved = 0;
        for parent in 0..base.len() {
            let (a, b) = (sum(&base, parent), sum(&varied, parent));
            assert!(
                (a - b).abs() < 1e-3 * a.max(1.0),
                "sum moved under {parent}: {a} vs {b}"
            );
        }
        for (a, b) in base.iter().zip(&varied) {
            if (a.diameter_mm - b.diameter_mm).abs() > 1e-3 {
                moved += 1;
            }
        }
        assert!(moved > base.len() / 2, "variation barely changed anything");
    }
}
