//! Meshing parameters: serde-readable, documented, validated.
//!
//! Lengths are millimetres. Fractions are of the local lumen radius. Every field has a default
//! (`MeshParams::default()`), so a TOML file only names what it changes.

use serde::{Deserialize, Serialize};

use super::MeshError;

/// Everything that shapes the lumen surface of a tree apart from the tree itself.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MeshParams {
    /// Grid spacing of the isosurface extraction, mm. The default 0.375 puts about 17 vertices
    /// around a 2 mm airway, which keeps it round (chord error under 2 % of the radius).
    /// Allowed 0.05–2.
    pub voxel_mm: f32,
    /// Blend radius of the smooth union at a bifurcation, as a fraction of the smallest radius
    /// meeting there: 0 gives a sharp crease, 1 a very rounded carina. Allowed 0–1.
    pub blend_fraction: f32,
    /// Distance between the centres of neighbouring cartilage rings along the trachea and main
    /// bronchi, mm. 6 gives 16–20 rings over a 110–120 mm trachea, as REFERENCE.md describes.
    /// Allowed 2–20.
    pub cartilage_ring_spacing_mm: f32,
    /// Width of one cartilage ridge along the airway, mm (REFERENCE.md: 1–2 mm). Allowed 0.5 to
    /// the ring spacing.
    pub cartilage_ring_width_mm: f32,
    /// How far a cartilage ridge stands into the lumen, mm; capped at 10 % of the branch's
    /// smallest radius. 0 turns the rings off. Allowed 0–1.5.
    pub cartilage_ring_depth_mm: f32,
    /// How far the posterior membranous wall of the trachea and main bronchi is pushed towards
    /// the axis, as a fraction of the radius (0.2: the flat wall lies at 0.8 × radius).
    /// Allowed 0–0.25, so that every centerline point stays 0.6 × radius from the wall.
    pub membranous_flattening: f32,
    /// Amplitude of the mucosal undulation, mm; capped at 10 % of the smallest branch radius of
    /// the tree. 0 turns it off. Allowed 0–0.3.
    pub mucosa_amplitude_mm: f32,
    /// Spatial frequency of the mucosal undulation, cycles per mm (0.3: bumps about 3 mm
    /// apart). Allowed 0.01–2.
    pub mucosa_frequency_per_mm: f32,
    /// Simplification tolerance as a fraction of the local airway radius: after extraction,
    /// vertices are merged while the surface moves less than this (0.02: a 2 mm airway keeps
    /// its voxel-level roundness, the trachea may use much larger triangles). 0 turns
    /// simplification off. Allowed 0–0.1.
    pub simplify_error_fraction: f32,
    /// Cap on the simplification tolerance, mm, so that cartilage ridges and the mucosal
    /// undulation keep their relief in wide airways. 0 turns simplification off. Allowed 0–0.5.
    pub simplify_max_error_mm: f32,
}

impl Default for MeshParams {
    fn default() -> Self {
        Self {
            voxel_mm: 0.375,
            blend_fraction: 0.5,
            cartilage_ring_spacing_mm: 6.0,
            cartilage_ring_width_mm: 2.0,
            cartilage_ring_depth_mm: 0.35,
            membranous_flattening: 0.2,
            mucosa_amplitude_mm: 0.06,
            mucosa_frequency_per_mm: 0.3,
            simplify_error_fraction: 0.02,
            simplify_max_error_mm: 0.03,
        }
    }
}

impl MeshParams {
    /// Checks every field against its documented range; the error names the field.
    pub fn validate(&self) -> Result<(), MeshError> {
        fn range(field: &'static str, v: f32, lo: f32, hi: f32) -> Result<(), MeshError> {
            if v.is_finite() && v >= lo && v <= hi {
                Ok(())
            } else {
                Err(MeshError::InvalidParam {
                    field,
                    value: v.to_string(),
                    allowed: format!("{lo} to {hi}"),
                })
            }
        }
        range("voxel_mm", self.voxel_mm, 0.05, 2.0)?;
        range("blend_fraction", self.blend_fraction, 0.0, 1.0)?;
        range(
            "cartilage_ring_spacing_mm",
            self.cartilage_ring_spacing_mm,
            2.0,
            20.0,
        )?;
        range(
            "cartilage_ring_width_mm",
            self.cartilage_ring_width_mm,
            0.5,
            self.cartilage_ring_spacing_mm,
        )?;
        range(
            "cartilage_ring_depth_mm",
            self.cartilage_ring_depth_mm,
            0.0,
            1.5,
        )?;
        range(
            "membranous_flattening",
            self.membranous_flattening,
            0.0,
            0.25,
        )?;
        range("mucosa_amplitude_mm", self.mucosa_amplitude_mm, 0.0, 0.3)?;
        range(
            "mucosa_frequency_per_mm",
            self.mucosa_frequency_per_mm,
            0.01,
            2.0,
        )?;
        range(
            "simplify_error_fraction",
            self.simplify_error_fraction,
            0.0,
            0.1,
        )?;
        range(
            "simplify_max_error_mm",
            self.simplify_max_error_mm,
            0.0,
            0.5,
        )?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid() {
        MeshParams::default()
            .validate()
            .expect("defaults are valid");
    }

    #[test]
    fn bad_values_name_the_field() {
        let cases: [(&str, fn(&mut MeshParams)); 11] = [
            ("voxel_mm", |p| p.voxel_mm = 0.0),
            ("voxel_mm", |p| p.voxel_mm = f32::NAN),
            ("blend_fraction", |p| p.blend_fraction = -0.1),
            ("cartilage_ring_spacing_mm", |p| {
                p.cartilage_ring_spacing_mm = 1.0
            }),
            ("cartilage_ring_width_mm", |p| {
                p.cartilage_ring_width_mm = 7.0
            }),
            ("cartilage_ring_depth_mm", |p| {
                p.cartilage_ring_depth_mm = f32::INFINITY
            }),
            ("membranous_flattening", |p| p.membranous_flattening = 0.5),
            ("mucosa_amplitude_mm", |p| p.mucosa_amplitude_mm = -1.0),
            ("mucosa_frequency_per_mm", |p| {
                p.mucosa_frequency_per_mm = 0.0
            }),
            ("simplify_error_fraction", |p| {
                p.simplify_error_fraction = 0.2
            }),
            ("simplify_max_error_mm", |p| p.simplify_max_error_mm = -0.1),
        ];
        for (field, spoil) in cases {
            let mut p = MeshParams::default();
            spoil(&mut p);
            let err = p.validate().expect_err(field);
            let msg = err.to_string();
            assert!(msg.contains(&format!("`{field}`")), "{field}: {msg}");
            assert!(msg.contains("allowed"), "{field}: {msg}");
        }
    }

    #[test]
    fn toml_reads_partial_files_and_rejects_unknown_fields() {
        let p: MeshParams = toml::from_str("voxel_mm = 0.5").expect("partial file");
        assert_eq!(p.voxel_mm, 0.5);
        assert_eq!(p.blend_fraction, MeshParams::default().blend_fraction);
        let err = toml::from_str::<MeshParams>("voxel = 0.5").expect_err("unknown field");
        assert!(err.to_string().contains("voxel"), "{err}");
    }
}
