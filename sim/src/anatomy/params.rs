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
    /// Relative per-patient variation (standard deviation as a fraction) of template lengths,
    /// diameters and lung dimensions, drawn from the seed; diameters vary zero-sum among the
    /// daughters of one branch point so that population means stay at the template's (see
    /// `template.rs`). 0 gives the template itself. Allowed 0–0.3.
    pub variation: f32,
    /// Per-patient variation of template branch headings, degrees (standard deviation). 0–20.
    pub heading_variation_deg: f32,
    /// Tracheal length, mm (before `scale`). Allowed 60–160.
    pub trachea_length_mm: f32,
    /// Tracheal lumen diameter, mm (before `scale`). Allowed 10–28. The adult default, 17.5, lies
    /// between Horsfield's 16.5 and Weibel's 18.
    pub trachea_diameter_mm: f32,
    /// Angle of the right main bronchus from the tracheal axis, degrees. Allowed 10–45.
    pub rmb_angle_deg: f32,
    /// Angle of the left main bronchus from the tracheal axis, degrees. Allowed 25–75.
    pub lmb_angle_deg: f32,
    /// Probability, drawn independently per patient and site, that a site where trifurcations
    /// are common trifurcates rather than bifurcating twice. The sites: right upper lobar (RB1,
    /// RB2, RB3 at once), bronchus intermedius (RML, RB6, RLL at once), left lower basal (LB7+8,
    /// LB9, LB10 at once) and the left upper division's segments (LB1+2 and LB3 into subsegments
    /// a, b, c). Allowed 0–1; the adult default is 0.3.
    pub trifurcation_probability: f32,
    /// Kitaoka's diameter exponent n: a daughter carrying the flow share r gets d·r^(1/n), so
    /// d_parent^n = d_1^n + d_2^n. Allowed 2.0–3.5. The adult default, 3.2, is a little above
    /// Kitaoka's 2.8 and Murray's 3: with the uneven splits of volume filling it is the value at
    /// which the grown population's per-generation mean diameters (generations 4–6) match
    /// Weibel's and Horsfield's tables; 2.8 shrinks each generation by about 24 % instead of
    /// their 20 %.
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
    /// Distal growth stops when a branch supplies less host volume than this, mm³ (the adult
    /// default, 1000 mm³ = 1 mL, is about seven host points: a guard against splitting thin
    /// slivers of lung; the diameter limit usually stops growth first). Allowed ≥ 0.
    pub min_volume_mm3: f32,
    /// Hard cap on the Weibel generation of any branch. Allowed 8–30.
    pub max_generation: u32,
    /// Mean amplitude of the gentle centerline curvature (the arc's largest distance from its
    /// chord), as a fraction of branch length; each branch draws between half and one and a half
    /// times this, the trachea a quarter of that. 0–0.1.
    pub curvature: f32,
    /// Number of host points sampled in the lungs to steer distal growth (Tawhai's volume
    /// filling: each point stands for an equal share of lung volume). Allowed 2000–200000.
    pub host_points: u32,
    /// Height of each lung's apex above the main carina, mm (before `scale`). Allowed 20–90.
    pub lung_apex_mm: f32,
    /// Mean depth of the lung bases below the main carina, mm (before `scale`); the base lies
    /// 25 mm deeper posteriorly and 25 mm shallower anteriorly, and the right base sits 10 mm
    /// higher than the left (the liver). Allowed 110–240.
    pub lung_base_mm: f32,
    /// Left–right width of each lung's half-ellipsoid before the mediastinum is cut away, mm
    /// (before `scale`). Allowed 70–170.
    pub lung_width_mm: f32,
    /// Antero-posterior depth of each lung, mm (before `scale`). Allowed 100–230.
    pub lung_depth_mm: f32,
    /// Half-width of the mediastinum excluded from both lungs, mm either side of the midline
    /// (before `scale`). Allowed 15–60.
    pub mediastinum_half_width_mm: f32,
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
            trachea_diameter_mm: 17.5,
            rmb_angle_deg: 25.0,
            lmb_angle_deg: 45.0,
            trifurcation_probability: 0.3,
            diameter_exponent: 3.2,
            length_to_diameter: 3.0,
            plane_rotation_deg: 90.0,
            max_branch_angle_deg: 60.0,
            min_diameter_mm: 2.0,
            min_volume_mm3: 1000.0,
            max_generation: 20,
            curvature: 0.03,
            host_points: 24_000,
            lung_apex_mm: 50.0,
            lung_base_mm: 170.0,
            lung_width_mm: 115.0,
            lung_depth_mm: 165.0,
            mediastinum_half_width_mm: 35.0,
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
        if !(self.min_volume_mm3.is_finite() && self.min_volume_mm3 >= 0.0) {
            return Err(AnatomyError::InvalidParam {
                field: "min_volume_mm3",
                value: self.min_volume_mm3.to_string(),
                allowed: "0 or more (finite)".to_owned(),
            });
        }
        if !(8..=30).contains(&self.max_generation) {
            return Err(AnatomyError::InvalidParam {
                field: "max_generation",
                value: self.max_generation.to_string(),
                allowed: "8 to 30".to_owned(),
            });
        }
        range("curvature", self.curvature, 0.0, 0.1)?;
        if !(2_000..=200_000).contains(&self.host_points) {
            return Err(AnatomyError::InvalidParam {
                field: "host_points",
                value: self.host_points.to_string(),
                allowed: "2000 to 200000".to_owned(),
            });
        }
        range("lung_apex_mm", self.lung_apex_mm, 20.0, 90.0)?;
        range("lung_base_mm", self.lung_base_mm, 110.0, 240.0)?;
        range("lung_width_mm", self.lung_width_mm, 70.0, 170.0)?;
        range("lung_depth_mm", self.lung_depth_mm, 100.0, 230.0)?;
        range(
            "mediastinum_half_width_mm",
            self.mediastinum_half_width_mm,
            15.0,
            60.0,
        )?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_through_toml_and_rejects_unknown_keys() {
        for name in ["adult", "small", "large"] {
            let p = TreeParams::preset(name).expect("preset");
            let text = toml::to_string(&p).expect("serialisable");
            let back: TreeParams = toml::from_str(&text).expect("parses back");
            assert_eq!(back, p, "{name}:\n{text}");
        }
        // Missing keys take the adult defaults.
        let partial: TreeParams = toml::from_str("scale = 0.9\n").expect("partial file");
        assert_eq!(partial.scale, 0.9);
        assert_eq!(
            partial.trachea_length_mm,
            TreeParams::adult().trachea_length_mm
        );
        let err = toml::from_str::<TreeParams>("scale = 1.0\ntrachea_lenght_mm = 100.0\n")
            .expect_err("misspelt key");
        assert!(err.to_string().contains("trachea_lenght_mm"), "{err}");
        assert!(TreeParams::preset("giant").is_err());
    }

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
