//! Host volumes for distal growth: two half-ellipsoid lungs split into lobes by fissure planes.
//!
//! After REFERENCE.md ("Host volumes for distal growth"): each lung is a half-ellipsoid whose
//! base is a sloping plane (deepest posteriorly) and whose apex rises above the carina; the
//! mediastinum (a slab either side of the midline) and, on the left, the heart (an ellipsoid,
//! anterior and inferior) are cut away. Oblique fissures separate the lower lobes (posterior and
//! inferior) from the upper lobes; on the right a horizontal fissure separates the middle lobe
//! (anterior and inferior) from the upper lobe. Every dimension is a parameter, scaled by
//! `TreeParams::scale`, and varied per patient from the seed.
//!
//! Growth samples the host with uniformly distributed points (each an equal share of volume):
//! a branch's flow is proportional to the number of points it supplies (Kitaoka, Tawhai).

use glam::Vec3;
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

use super::{Lobe, TreeParams};
use crate::seed;

/// The right base sits this much higher than the left one (the liver), mm before scale.
const RIGHT_BASE_RAISE_MM: f32 = 10.0;
/// The base lies this much deeper posteriorly (and shallower anteriorly) than its mean, mm.
const BASE_SLOPE_MM: f32 = 25.0;
/// Antero-posterior centre of the lungs, mm posterior of the carina (the carina sits a little
/// anterior of the chest's middle: the oesophagus and spine lie behind it).
const LUNG_CENTER_Y_MM: f32 = 10.0;
/// How far each half-ellipsoid reaches into the mediastinal slab before the slab is cut away,
/// mm; gives the lungs a flat medial face of realistic size at the hilum.
const MEDIAL_OVERLAP_MM: f32 = 15.0;
/// Heights of the oblique fissures where they meet the posterior lung surface, mm above the
/// carina (the left one starts higher, at about T3–T4).
const RIGHT_OBLIQUE_POSTERIOR_Z_MM: f32 = -5.0;
const LEFT_OBLIQUE_POSTERIOR_Z_MM: f32 = 15.0;
/// Where the oblique fissures meet the base: this fraction of the half-depth in front of the
/// lung's centre (further forward on the right, where the middle lobe is a narrow wedge).
const RIGHT_OBLIQUE_ANTERIOR_REACH: f32 = 0.7;
const LEFT_OBLIQUE_ANTERIOR_REACH: f32 = 0.5;
/// The right horizontal fissure, mm above the carina (negative: below it). Set, with the
/// oblique fissures above, so that the lobes of this half-ellipsoid lung get the usual shares
/// of lung volume: about RUL 16 %, RML 10 %, RLL 25 %, LUL 25 %, LLL 24 %.
const HORIZONTAL_FISSURE_Z_MM: f32 = -60.0;
/// The heart: centre (left, anterior, inferior of the carina) and semi-axes, mm.
const HEART_CENTER_MM: [f32; 3] = [30.0, -30.0, -115.0];
const HEART_SEMI_AXES_MM: [f32; 3] = [60.0, 50.0, 45.0];
/// Per-patient shift of fissures and heart per unit of `variation`, mm (so variation 0.08 moves
/// a fissure by about 8 mm, one standard deviation).
const SHIFT_PER_VARIATION_MM: f32 = 100.0;

/// One lung: a half-ellipsoid over a sloping base.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lung {
    /// Left–right centre of the ellipsoid, mm (negative for the right lung).
    pub center_x_mm: f32,
    /// Antero-posterior centre, mm.
    pub center_y_mm: f32,
    /// Left–right semi-axis at the base, mm.
    pub half_width_mm: f32,
    /// Antero-posterior semi-axis at the base, mm.
    pub half_depth_mm: f32,
    /// Height of the apex, mm.
    pub apex_z_mm: f32,
    /// Height of the base at the anterior surface, mm.
    pub base_anterior_z_mm: f32,
    /// Height of the base at the posterior surface, mm.
    pub base_posterior_z_mm: f32,
}

impl Lung {
    /// Height of the base under antero-posterior position `y_mm`.
    fn base_z_mm(&self, y_mm: f32) -> f32 {
        let t = ((y_mm - (self.center_y_mm - self.half_depth_mm)) / (2.0 * self.half_depth_mm))
            .clamp(0.0, 1.0);
        self.base_anterior_z_mm + (self.base_posterior_z_mm - self.base_anterior_z_mm) * t
    }

    /// Whether `p` lies inside the half-ellipsoid (mediastinum and heart not yet removed).
    pub fn contains(&self, p: Vec3) -> bool {
        let base = self.base_z_mm(p.y);
        let height = self.apex_z_mm - base;
        if height <= 0.0 || p.z < base || p.z > self.apex_z_mm {
            return false;
        }
        let t = (p.z - base) / height;
        let shrink2 = 1.0 - t * t;
        let dx = (p.x - self.center_x_mm) / self.half_width_mm;
        let dy = (p.y - self.center_y_mm) / self.half_depth_mm;
        dx * dx + dy * dy <= shrink2
    }
}

/// An oblique fissure as a plane containing the left–right axis: `z = z0 + slope · (y − y0)`.
/// The lower lobe lies below it (posterior and inferior).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fissure {
    /// A reference antero-posterior position, mm.
    pub y0_mm: f32,
    /// The fissure's height there, mm.
    pub z0_mm: f32,
    /// Rise in z per mm towards posterior.
    pub slope: f32,
}

impl Fissure {
    /// Whether `p` lies below the fissure, on the lower lobe's side.
    pub fn below(&self, p: Vec3) -> bool {
        p.z < self.z0_mm + self.slope * (p.y - self.y0_mm)
    }
}

/// Both lungs with their exclusions and fissures, for one patient.
#[derive(Clone, Debug, PartialEq)]
pub struct Hosts {
    /// The right lung (negative x).
    pub right: Lung,
    /// The left lung (positive x).
    pub left: Lung,
    /// Points with |x| below this belong to the mediastinum, mm.
    pub mediastinum_half_width_mm: f32,
    /// Centre of the heart ellipsoid excluded from the left lung, mm.
    pub heart_center_mm: Vec3,
    /// Semi-axes of the heart ellipsoid, mm.
    pub heart_semi_axes_mm: Vec3,
    /// The right oblique fissure.
    pub right_oblique: Fissure,
    /// Height of the right horizontal fissure, mm.
    pub right_horizontal_z_mm: f32,
    /// The left oblique fissure.
    pub left_oblique: Fissure,
}

/// Host points sampled uniformly in the lungs, each with its lobe.
#[derive(Clone, Debug, PartialEq)]
pub struct HostSample {
    /// Point positions, LPS world mm.
    pub points_mm: Vec<Vec3>,
    /// The lobe of each point.
    pub lobes: Vec<Lobe>,
    /// Lung volume each point stands for, mm³.
    pub volume_per_point_mm3: f32,
}

/// A standard normal draw clipped to ±2.5 so that no patient is grotesque.
pub(crate) fn clipped_normal(rng: &mut impl Rng) -> f32 {
    let z: f32 = StandardNormal.sample(rng);
    z.clamp(-2.5, 2.5)
}

impl Hosts {
    /// The host volumes of the patient grown from `params` and `seed`.
    pub fn new(params: &TreeParams, seed: u64) -> Hosts {
        let mut rng = seed::stream(seed, "anatomy.hosts", 0);
        let v = params.variation;
        let s = params.scale;
        let mut vary = |value: f32| value * (1.0 + v * clipped_normal(&mut rng));
        let apex = vary(params.lung_apex_mm) * s;
        let base = vary(params.lung_base_mm) * s;
        let half_width = vary(params.lung_width_mm) * s * 0.5;
        let half_depth = vary(params.lung_depth_mm) * s * 0.5;
        let mediastinum = params.mediastinum_half_width_mm * s;
        let center_y = LUNG_CENTER_Y_MM * s;
        let center_x = mediastinum - MEDIAL_OVERLAP_MM * s + half_width;
        let slope_mm = BASE_SLOPE_MM * s;
        let raise = RIGHT_BASE_RAISE_MM * s;
        let lung = |sign: f32, raise: f32| Lung {
            center_x_mm: sign * center_x,
            center_y_mm: center_y,
            half_width_mm: half_width,
            half_depth_mm: half_depth,
            apex_z_mm: apex,
            base_anterior_z_mm: -base + slope_mm + raise,
            base_posterior_z_mm: -base - slope_mm + raise,
        };
        let right = lung(-1.0, raise);
        let left = lung(1.0, 0.0);
        let mut shift = || v * SHIFT_PER_VARIATION_MM * s * clipped_normal(&mut rng);
        // Oblique fissures run from the posterior surface near the carina's level down and
        // forward to the base, meeting it a quarter of the depth in front of the lung's centre.
        let oblique = |lung: &Lung, z_post: f32, ant_frac: f32| {
            let y_post = lung.center_y_mm + lung.half_depth_mm;
            let y_ant = lung.center_y_mm - ant_frac * lung.half_depth_mm;
            Fissure {
                y0_mm: y_post,
                z0_mm: z_post,
                slope: (z_post - lung.base_anterior_z_mm) / (y_post - y_ant),
            }
        };
        let right_oblique = oblique(
            &right,
            RIGHT_OBLIQUE_POSTERIOR_Z_MM * s + shift(),
            RIGHT_OBLIQUE_ANTERIOR_REACH,
        );
        let left_oblique = oblique(
            &left,
            LEFT_OBLIQUE_POSTERIOR_Z_MM * s + shift(),
            LEFT_OBLIQUE_ANTERIOR_REACH,
        );
        let right_horizontal_z_mm = HORIZONTAL_FISSURE_Z_MM * s + shift();
        let heart_center_mm = Vec3::new(
            HEART_CENTER_MM[0] * s + shift(),
            HEART_CENTER_MM[1] * s + shift(),
            HEART_CENTER_MM[2] * s + shift(),
        );
        Hosts {
            right,
            left,
            mediastinum_half_width_mm: mediastinum,
            heart_center_mm,
            heart_semi_axes_mm: Vec3::from(HEART_SEMI_AXES_MM) * s,
            right_oblique,
            right_horizontal_z_mm,
            left_oblique,
        }
    }

    /// Whether `p` is lung tissue (inside a lung, outside mediastinum and heart).
    pub fn contains(&self, p: Vec3) -> bool {
        self.lobe_at(p).is_some()
    }

    /// The lobe containing `p`, or `None` outside both lungs.
    pub fn lobe_at(&self, p: Vec3) -> Option<Lobe> {
        if p.x.abs() < self.mediastinum_half_width_mm {
            return None;
        }
        if p.x < 0.0 {
            if !self.right.contains(p) {
                return None;
            }
            Some(if self.right_oblique.below(p) {
                Lobe::RLL
            } else if p.z < self.right_horizontal_z_mm {
                Lobe::RML
            } else {
                Lobe::RUL
            })
        } else {
            if !self.left.contains(p) {
                return None;
            }
            let q = (p - self.heart_center_mm) / self.heart_semi_axes_mm;
            if q.length_squared() <= 1.0 {
                return None;
            }
            Some(if self.left_oblique.below(p) {
                Lobe::LLL
            } else {
                Lobe::LUL
            })
        }
    }

    /// Corners of a box holding both lungs, mm.
    pub fn bounds_mm(&self) -> (Vec3, Vec3) {
        let lo = |l: &Lung| {
            Vec3::new(
                l.center_x_mm - l.half_width_mm,
                l.center_y_mm - l.half_depth_mm,
                l.base_anterior_z_mm.min(l.base_posterior_z_mm),
            )
        };
        let hi = |l: &Lung| {
            Vec3::new(
                l.center_x_mm + l.half_width_mm,
                l.center_y_mm + l.half_depth_mm,
                l.apex_z_mm,
            )
        };
        (
            lo(&self.right).min(lo(&self.left)),
            hi(&self.right).max(hi(&self.left)),
        )
    }

    /// `count` points uniformly distributed in the lungs, drawn from the seed's host stream.
    pub fn sample(&self, count: usize, seed: u64) -> HostSample {
        let mut rng = seed::stream(seed, "anatomy.host_points", 0);
        let (lo, hi) = self.bounds_mm();
        let extent = hi - lo;
        let mut points_mm = Vec::with_capacity(count);
        let mut lobes = Vec::with_capacity(count);
        let mut tries: u64 = 0;
        // The lungs fill well over a third of their box, so this ends after a few times `count`
        // tries; the cap only guards against a degenerate box.
        let max_tries = 64 * count as u64;
        while points_mm.len() < count && tries < max_tries {
            tries += 1;
            let p = lo + extent * Vec3::new(rng.random(), rng.random(), rng.random());
            if let Some(lobe) = self.lobe_at(p) {
                points_mm.push(p);
                lobes.push(lobe);
            }
        }
        let box_volume = extent.x * extent.y * extent.z;
        let lung_volume = box_volume * points_mm.len() as f32 / tries.max(1) as f32;
        let volume_per_point_mm3 = lung_volume / points_mm.len().max(1) as f32;
        HostSample {
            points_mm,
            lobes,
            volume_per_point_mm3,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lobes_have_plausible_shares_and_positions() {
        let params = TreeParams::adult();
        let hosts = Hosts::new(&params, 3);
        let sample = hosts.sample(20_000, 3);
        assert_eq!(sample.points_mm.len(), 20_000);
        let share =
            |lobe: Lobe| sample.lobes.iter().filter(|l| **l == lobe).count() as f32 / 20_000.0;
        // Lobar volume shares of adult lungs are roughly RUL 0.2, RML 0.1, RLL 0.25, LUL 0.25,
        // LLL 0.2; accept a band around each.
        let all: Vec<(Lobe, f32)> = Lobe::ALL.iter().map(|l| (*l, share(*l))).collect();
        for (lobe, lo, hi) in [
            (Lobe::RUL, 0.12, 0.25),
            (Lobe::RML, 0.06, 0.14),
            (Lobe::RLL, 0.18, 0.32),
            (Lobe::LUL, 0.18, 0.32),
            (Lobe::LLL, 0.16, 0.30),
        ] {
            let s = share(lobe);
            assert!((lo..=hi).contains(&s), "{lobe:?} share {s}; all {all:?}");
        }
        // Total volume of both lungs: a few litres.
        let litres = sample.volume_per_point_mm3 * 20_000.0 / 1e6;
        assert!((2.5..6.0).contains(&litres), "lung volume {litres} L");
        for (p, lobe) in sample.points_mm.iter().zip(&sample.lobes) {
            assert!(p.x.abs() >= hosts.mediastinum_half_width_mm);
            match lobe {
                Lobe::RUL | Lobe::RML | Lobe::RLL => assert!(p.x < 0.0),
                Lobe::LUL | Lobe::LLL => assert!(p.x > 0.0),
            }
        }
    }

    #[test]
    fn excludes_mediastinum_and_heart() {
        let hosts = Hosts::new(&TreeParams::adult(), 1);
        assert_eq!(hosts.lobe_at(Vec3::new(0.0, 0.0, -50.0)), None);
        assert_eq!(hosts.lobe_at(hosts.heart_center_mm), None);
        assert_eq!(hosts.lobe_at(Vec3::new(0.0, 0.0, 500.0)), None);
        assert_eq!(hosts.lobe_at(Vec3::new(-80.0, 10.0, 20.0)), Some(Lobe::RUL));
        assert_eq!(
            hosts.lobe_at(Vec3::new(-80.0, 60.0, -120.0)),
            Some(Lobe::RLL)
        );
    }

    #[test]
    fn same_seed_same_points() {
        let params = TreeParams::adult();
        let a = Hosts::new(&params, 9).sample(2_000, 9);
        let b = Hosts::new(&params, 9).sample(2_000, 9);
        assert_eq!(a, b);
        let c = Hosts::new(&params, 10).sample(2_000, 10);
        assert_ne!(a.points_mm, c.points_mm);
    }
}
