//! The procedural mucosa pattern, baked from `noise` into a tileable texture in surface
//! coordinates.
//!
//! The texture stores *pattern* channels, not colours: `[base, vessels, capillaries, wetness]`,
//! each in `[0, 1]`. Colours come from [`super::Appearance`] at shading time
//! ([`super::shading::mucosa_albedo`]), so appearance can change without a re-bake, and a GPU
//! renderer uploads [`MucosaTexture::texels`] as an `rgba32float` texture and samples it exactly
//! like [`MucosaTexture::sample`] (bilinear, repeat in both directions, texel centres at
//! `(i + 0.5) / size`).
//!
//! Texture coordinates of a surface point with `[along_mm, around_rad]` on branch `b`:
//! `s = along_mm / along_period_mm + offset_b.0`, `t = around_rad / 2π + offset_b.1`, with
//! [`branch_texture_offset`], so that branches do not share one vessel pattern.
//!
//! Tileable by construction: texel `(i, j)` samples 4-D Perlin noise on a flat torus,
//! `(R_a cos α, R_a sin α, R_b cos β, R_b sin β)` with `α = 2π i / W`, `β = 2π j / H`,
//! `R_a = along_period_mm / 2π` and `R_b = reference_radius_mm`, so distances in noise space are
//! millimetres along the branch and around a wall of the reference radius.

use std::f64::consts::TAU;

use noise::{NoiseFn, Perlin};
use rand::Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::RenderError;
use crate::seed;

/// How the mucosa pattern is baked. Lengths are millimetres on the wall.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TextureParams {
    /// Texels along the branch (one period).
    pub along_texels: u32,
    /// Texels around the branch (2π).
    pub around_texels: u32,
    /// Length along the branch after which the pattern repeats, mm.
    pub along_period_mm: f32,
    /// The wall radius at which `around` distances match `along` distances, mm.
    pub reference_radius_mm: f32,
    /// Size of the mottled base colour variation, mm.
    pub base_scale_mm: f32,
    /// Mesh size of the vessel network, mm.
    pub vessel_scale_mm: f32,
    /// Width of the vessel lines as a fraction of the noise range (thin: 0.03–0.1).
    pub vessel_width: f32,
    /// Mesh size of the fine capillary network, mm.
    pub capillary_scale_mm: f32,
    /// Size of the wet patches that modulate the highlights (Elhelw et al.), mm.
    pub wetness_scale_mm: f32,
}

impl Default for TextureParams {
    fn default() -> Self {
        Self {
            along_texels: 512,
            around_texels: 512,
            along_period_mm: 64.0,
            reference_radius_mm: 6.0,
            base_scale_mm: 5.0,
            vessel_scale_mm: 4.5,
            vessel_width: 0.05,
            capillary_scale_mm: 1.5,
            wetness_scale_mm: 1.5,
        }
    }
}

impl TextureParams {
    /// Checks sizes (1..=4096 texels) and lengths (finite, > 0).
    pub fn validate(&self) -> Result<(), RenderError> {
        for (field, v) in [
            ("along_texels", self.along_texels),
            ("around_texels", self.around_texels),
        ] {
            if v == 0 || v > 4096 {
                return Err(RenderError::InvalidParam {
                    field,
                    value: v.to_string(),
                    allowed: "1..=4096 texels".into(),
                });
            }
        }
        for (field, v) in [
            ("along_period_mm", self.along_period_mm),
            ("reference_radius_mm", self.reference_radius_mm),
            ("base_scale_mm", self.base_scale_mm),
            ("vessel_scale_mm", self.vessel_scale_mm),
            ("vessel_width", self.vessel_width),
            ("capillary_scale_mm", self.capillary_scale_mm),
            ("wetness_scale_mm", self.wetness_scale_mm),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(RenderError::InvalidParam {
                    field,
                    value: v.to_string(),
                    allowed: "a finite number > 0".into(),
                });
            }
        }
        Ok(())
    }
}

/// The baked mucosa pattern: `along_texels × around_texels` texels, row-major with the along
/// index fastest (`texels[j * along_texels + i]`), channels `[base, vessels, capillaries,
/// wetness]` in `[0, 1]`.
#[derive(Clone, Debug, PartialEq)]
pub struct MucosaTexture {
    /// Texels along the branch.
    pub along_texels: u32,
    /// Texels around the branch.
    pub around_texels: u32,
    /// Along-branch repeat length, mm.
    pub along_period_mm: f32,
    /// The pattern channels.
    pub texels: Vec<[f32; 4]>,
}

fn smoothstep(e0: f64, e1: f64, x: f64) -> f64 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

impl MucosaTexture {
    /// A 1×1 texture with the plain base colour and no vessels, for renderers that need no
    /// appearance (depth-only users, quick tests); costs nothing to make.
    pub fn flat() -> MucosaTexture {
        MucosaTexture {
            along_texels: 1,
            around_texels: 1,
            along_period_mm: 64.0,
            texels: vec![[0.5, 0.0, 0.0, 0.5]],
        }
    }

    /// Bakes the pattern for `seed` (noise seeds come from `seed::stream(seed,
    /// "render.mucosa", 0)`), in parallel over rows; identical at any thread count.
    pub fn bake(seed: u64, params: &TextureParams) -> Result<MucosaTexture, RenderError> {
        params.validate()?;
        let mut rng = seed::stream(seed, "render.mucosa", 0);
        let seeds: [u32; 8] = std::array::from_fn(|_| rng.random());
        let noises = seeds.map(Perlin::new);
        let w = params.along_texels as usize;
        let h = params.around_texels as usize;
        let ra = f64::from(params.along_period_mm) / TAU;
        let rb = f64::from(params.reference_radius_mm);
        let p = params.clone();
        let rows: Vec<Vec<[f32; 4]>> = (0..h)
            .into_par_iter()
            .map(|j| {
                (0..w)
                    .map(|i| {
                        let alpha = TAU * i as f64 / w as f64;
                        let beta = TAU * j as f64 / h as f64;
                        texel(&noises, &p, ra, rb, alpha, beta)
                    })
                    .collect()
            })
            .collect();
        Ok(MucosaTexture {
            along_texels: params.along_texels,
            around_texels: params.around_texels,
            along_period_mm: params.along_period_mm,
            texels: rows.concat(),
        })
    }

    /// Bilinear sample with wrap-around at texture coordinates `(s, t)` (one period = 1).
    pub fn sample(&self, s: f32, t: f32) -> [f32; 4] {
        let w = self.along_texels as usize;
        let h = self.around_texels as usize;
        let x = (s - s.floor()) * w as f32 - 0.5;
        let y = (t - t.floor()) * h as f32 - 0.5;
        let x0 = x.floor();
        let y0 = y.floor();
        let fx = x - x0;
        let fy = y - y0;
        // x0 ∈ [-1, w - 1]: wrap with rem_euclid.
        let i0 = (x0 as i64).rem_euclid(w as i64) as usize;
        let j0 = (y0 as i64).rem_euclid(h as i64) as usize;
        let i1 = (i0 + 1) % w;
        let j1 = (j0 + 1) % h;
        let t00 = self.texels[j0 * w + i0];
        let t10 = self.texels[j0 * w + i1];
        let t01 = self.texels[j1 * w + i0];
        let t11 = self.texels[j1 * w + i1];
        std::array::from_fn(|k| {
            let top = t00[k] + (t10[k] - t00[k]) * fx;
            let bottom = t01[k] + (t11[k] - t01[k]) * fx;
            top + (bottom - top) * fy
        })
    }

    /// The texture coordinates of a surface point on branch `branch_id`.
    pub fn coords(&self, along_mm: f32, around_rad: f32, branch_id: u32) -> (f32, f32) {
        let [oa, ob] = branch_texture_offset(branch_id);
        (
            along_mm / self.along_period_mm + oa,
            around_rad * (1.0 / std::f32::consts::TAU) + ob,
        )
    }
}

/// One texel's pattern at torus angles `(alpha, beta)`.
fn texel(n: &[Perlin; 8], p: &TextureParams, ra: f64, rb: f64, alpha: f64, beta: f64) -> [f32; 4] {
    let at = |alpha: f64, beta: f64, scale_mm: f64| {
        [
            ra * alpha.cos() / scale_mm,
            ra * alpha.sin() / scale_mm,
            rb * beta.cos() / scale_mm,
            rb * beta.sin() / scale_mm,
        ]
    };
    // Mottled base: three octaves.
    let base_scale = f64::from(p.base_scale_mm);
    let mut base = 0.0;
    let mut amp = 0.5;
    let mut scale = base_scale;
    for _ in 0..3 {
        base += amp * n[0].get(at(alpha, beta, scale));
        amp *= 0.5;
        scale *= 0.5;
    }
    let base = (0.5 + base).clamp(0.0, 1.0);

    // Vessels: thin lines along the zero set of domain-warped Perlin noise (a ridged field),
    // shown in patches so the network fades in and out like subepithelial vessels.
    let vessel_scale = f64::from(p.vessel_scale_mm);
    let warp = 0.35 * vessel_scale;
    let wa = warp / ra * n[1].get(at(alpha, beta, vessel_scale * 1.3));
    let wb = warp / rb * n[2].get(at(alpha, beta, vessel_scale * 1.3));
    let width = f64::from(p.vessel_width);
    let ridge = n[3].get(at(alpha + wa, beta + wb, vessel_scale)).abs();
    let patch = smoothstep(-0.25, 0.3, n[4].get(at(alpha, beta, vessel_scale * 2.0)));
    let vessels = (1.0 - smoothstep(0.0, width, ridge)) * (0.35 + 0.65 * patch);

    let cap_scale = f64::from(p.capillary_scale_mm);
    let cap_ridge = n[5]
        .get(at(alpha + 0.5 * wa, beta + 0.5 * wb, cap_scale))
        .abs();
    let cap_patch = smoothstep(-0.1, 0.4, n[6].get(at(alpha, beta, cap_scale * 3.0)));
    let capillaries = (1.0 - smoothstep(0.0, 0.8 * width, cap_ridge)) * cap_patch;

    let wet = smoothstep(
        -0.35,
        0.35,
        n[7].get(at(alpha, beta, f64::from(p.wetness_scale_mm))),
    );
    [base as f32, vessels as f32, capillaries as f32, wet as f32]
}

/// A fixed per-branch texture offset in `[0, 1)²` from an integer hash of the branch id
/// (u32 wrapping arithmetic only, so WGSL reproduces it exactly).
pub fn branch_texture_offset(branch_id: u32) -> [f32; 2] {
    let mut h = branch_id
        .wrapping_mul(0x9e37_79b1)
        .wrapping_add(0x7f4a_7c15);
    h ^= h >> 16;
    h = h.wrapping_mul(0x85eb_ca6b);
    h ^= h >> 13;
    h = h.wrapping_mul(0xc2b2_ae35);
    h ^= h >> 16;
    [
        (h & 0xffff) as f32 * (1.0 / 65536.0),
        (h >> 16) as f32 * (1.0 / 65536.0),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> TextureParams {
        TextureParams {
            along_texels: 64,
            around_texels: 32,
            ..TextureParams::default()
        }
    }

    #[test]
    fn bake_is_deterministic_and_seeded() {
        let a = MucosaTexture::bake(3, &small()).expect("bakes");
        let b = MucosaTexture::bake(3, &small()).expect("bakes");
        let c = MucosaTexture::bake(4, &small()).expect("bakes");
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert!(a.texels.iter().flatten().all(|v| (0.0..=1.0).contains(v)));
        // Some vessels, mostly plain mucosa.
        let vessel_share =
            a.texels.iter().filter(|t| t[1] > 0.5).count() as f32 / a.texels.len() as f32;
        assert!(vessel_share > 0.005 && vessel_share < 0.3, "{vessel_share}");
    }

    #[test]
    fn sampling_wraps_and_hits_texel_centres() {
        let tex = MucosaTexture::bake(3, &small()).expect("bakes");
        let (w, h) = (64.0, 32.0);
        // At a texel centre the sample is the texel.
        let s = tex.sample(5.5 / w, 7.5 / h);
        assert_eq!(s, tex.texels[7 * 64 + 5]);
        // One period further is the same point.
        let a = tex.sample(0.3, 0.7);
        let b = tex.sample(1.3, -0.3);
        for k in 0..4 {
            assert!((a[k] - b[k]).abs() < 1e-5);
        }
        // Halfway across the wrap seam blends the last and first texels.
        let seam = tex.sample(0.0, 0.5 / h);
        let expected = 0.5 * (tex.texels[63][0] + tex.texels[0][0]);
        assert!((seam[0] - expected).abs() < 1e-6);
    }

    #[test]
    fn branch_offsets_differ() {
        let a = branch_texture_offset(0);
        let b = branch_texture_offset(1);
        assert_ne!(a, b);
        assert!(a.iter().chain(&b).all(|v| (0.0..1.0).contains(v)));
    }

    #[test]
    fn bad_params_are_rejected() {
        let p = TextureParams {
            vessel_scale_mm: 0.0,
            ..TextureParams::default()
        };
        let err = MucosaTexture::bake(1, &p).expect_err("invalid");
        assert!(err.to_string().contains("vessel_scale_mm"), "{err}");
    }
}
