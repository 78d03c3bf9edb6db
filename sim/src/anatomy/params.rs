//! Growth parameters: serde-readable, documented, validated.
//!
//! Lengths are millimetres and angles are degrees here, because these values are written by
//! people in TOML files; the growth code converts angles to radians once.

use serde::{Deserialize, Serialize};

use super::AnatomyError;

/// Everything that shapes a grown tree apart from the seed. `TreeParams::adult()` is the
/// default preset; `scale` makes smaller or larger patients.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TreeParams {
    /// Uniform size factor applied to every length and diameter (1.0 = adult; 0.6–1.3 allowed).
    pub scale: f32,
    /// Relative per-patient variation (standard deviation as a fraction) of template lengths and
    /// diameters, drawn from the seed. 0 gives the template itself. Allowed 0–0.3.
    pub variation: f32,
    /// Per-patient variation of template branch headings, degrees (standard deviation). 0–20.
    pub heading_variation_deg: f32,
    /// Tracheal length, mm (before `scale`). Allowed 60–160.
    pub trachea_length_mm: f32,
    /// Tracheal lumen diameter, mm (before `scale`). Allowed 10–28.
    pub trachea_diameter_mm: f32,
    /// Angle of the right main bronchus from the tracheal axis, degrees. Allowed 10–45.
    pub rmb_angle_deg: f32,
    /// Angle of the left main bronchus from the tracheal axis, degrees. Allowed 25–75.
    pub lmb_angle_deg: f32,
    /// Probability that a site where trifurcations are common (right upper lobar, left upper
    /// division, left lower basal) trifurcates rather than bifurcating twice. Allowed 0–1.
    pub trifurcation_probability: f32,
    /// Kitaoka's diameter exponent n in d_parent^n = d_1^n + d_2^n. Allowed 2.0–3.5.
    pub diameter_exponent: f32,
    /// Distal branch length as a multiple of its diameter. Allowed 1.5–6.
    pub length_to_diameter: f32,
    /// Rotation of each distal branching plane about the parent axis, relative to the parent's
    /// own plane, degrees (Kitaoka: about 90). Allowed 0–180.
    pub plane_rotation_deg: f32,
    /// Largest daughter branching angle allowed in distal growth, degrees. Allowed 20–90.
    pub max_branch_angle_deg: f32,
    /// Distal growth stops below this lumen diameter, mm (after `scale`). Must be positive and
    /// below the tracheal diameter.
    pub min_diameter_mm: f32,
    /// Distal growth stops when a branch supplies less host volume than this, mm³. Allowed ≥ 0.
    pub min_volume_mm3: f32,
    /// Hard cap on the Weibel generation of any branch. Allowed 8–30.
    pub max_generation: u32,
    /// Amplitude of the gentle centerline curvature, as a fraction of branch length. 0–0.1.
    pub curvature: f32,
}

impl Default for TreeParams {
    fn default() -> Self {
        Self::adult()
    }
}

impl TreeParams {
    /// The adult preset: template values near the middle of REFERENCE.md's ranges.
    pub fn adult() -> Self {
        Self {
            scale: 1.0,
            variation: 0.08,
            heading_variation_deg: 6.0,
            trachea_length_mm: 115.0,
            trachea_diameter_mm: 18.0,
            rmb_angle_deg: 25.0,
            lmb_angle_deg: 45.0,
            trifurcation_probability: 0.3,
            diameter_exponent: 2.8,
            length_to_diameter: 3.0,
            plane_rotation_deg: 90.0,
            max_branch_angle_deg: 60.0,
            min_diameter_mm: 2.0,
            min_volume_mm3: 30.0,
            max_generation: 20,
            curvature: 0.03,
        }
    }

    /// A named preset: `"adult"`, `"small"` (scale 0.8) or `"large"` (scale 1.15).
    pub fn preset(name: &str) -> Result<Self, AnatomyError> {
        let mut p = Self::adult();
        match name {
            "adult" => {}
            "small" => p.scale = 0.8,
            "large" => p.scale = 1.15,
            other => {
                return Err(AnatomyError::UnknownPreset {
                    name: other.to_owned(),
                });
            }
        }
        Ok(p)
    }

    /// Checks every field against its documented range; the error names the field.
    pub fn validate(&self) -> Result<(), AnatomyError> {
        fn range(field: &'static str, v: f32, lo: f32, hi: f32) -> Result<(), AnatomyError> {
            if v.is_finite() && v >= lo && v <= hi {
                Ok(())
            } else {
                Err(AnatomyError::InvalidParam {
                    field,
                    value: v.to_string(),
                    allowed: format!("{lo} to {hi}"),
                })
            }
        }
        range("scale", self.scale, 0.6, 1.3)?;
        range("variation", self.variation, 0.0, 0.3)?;
        range(
            "heading_variation_deg",
            self.heading_variation_deg,
            0.0,
            20.0,
        )?;
        range("trachea_length_mm", self.trachea_length_mm, 60.0, 160.0)?;
        range("trachea_diameter_mm", self.trachea_diameter_mm, 10.0, 28.0)?;
        range("rmb_angle_deg", self.rmb_angle_deg, 10.0, 45.0)?;
        range("lmb_angle_deg", self.lmb_angle_deg, 25.0, 75.0)?;
        range(
            "trifurcation_probability",
            self.trifurcation_probability,
            0.0,
            1.0,
        )?;
        range("diameter_exponent", self.diameter_exponent, 2.0, 3.5)?;
        range("length_to_diameter", self.length_to_diameter, 1.5, 6.0)?;
        range("plane_rotation_deg", self.plane_rotation_deg, 0.0, 180.0)?;
        range(
            "max_branch_angle_deg",
            self.max_branch_angle_deg,
            20.0,
            90.0,
        )?;
        let trachea_d = self.trachea_diameter_mm * self.scale;
        if !(self.min_diameter_mm.is_finite()
            && self.min_diameter_mm > 0.0
            && self.min_diameter_mm < trachea_d)
        {
            return Err(AnatomyError::InvalidParam {
                field: "min_diameter_mm",
                value: self.min_diameter_mm.to_string(),
                allowed: format!("above 0 and below the tracheal diameter ({trachea_d} mm)"),
            });
        }
        range("min_volume_mm3", self.min_volume_mm3, 0.0, f32::MAX)?;
        if !(8..=30).contains(&self.max_generation) {
            return Err(AnatomyError::InvalidParam {
                field: "max_generation",
                value: self.max_generation.to_string(),
                allowed: "8 to 30".to_owned(),
            });
        }
        range("curvature", self.curvature, 0.0, 0.1)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adult_is_valid_and_bad_values_name_the_field() {
        TreeParams::adult()
            .validate()
            .expect("adult preset is valid");
        let mut p = TreeParams::adult();
        p.min_diameter_mm = 30.0;
        let err = p.validate().expect_err("min diameter above trachea");
        assert!(err.to_string().contains("min_diameter_mm"), "{err}");
        let mut p = TreeParams::adult();
        p.scale = f32::NAN;
        assert!(p.validate().expect_err("NaN").to_string().contains("scale"));
        let mut p = TreeParams::adult();
        p.lmb_angle_deg = 120.0;
        assert!(
            p.validate()
                .expect_err("angle")
                .to_string()
                .contains("lmb_angle_deg")
        );
    }
}
