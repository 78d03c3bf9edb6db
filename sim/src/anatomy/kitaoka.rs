//! Kitaoka's flow-dividing rules (Kitaoka et al. 1999, J Appl Physiol 87:2207).
//!
//! Flow through a branch is proportional to the volume it supplies. A daughter that carries the
//! share `r` of its parent's flow gets the diameter `d · r^(1/n)` and leaves the parent's axis at
//! the angle θ with `cos θ = (1 + r^(4/n) − (1−r)^(4/n)) / (2 r^(2/n))` (minimum power loss and
//! wall shear, their equations 3–4). The major daughter (large `r`) therefore barely turns while
//! the minor one turns away steeply.

/// Diameter of a daughter that carries `flow_share` (0–1) of its parent's flow, millimetres.
pub fn daughter_diameter_mm(parent_diameter_mm: f32, flow_share: f32, exponent: f32) -> f32 {
    parent_diameter_mm * flow_share.clamp(0.0, 1.0).powf(1.0 / exponent)
}

/// Angle between the parent's axis and a daughter that carries `flow_share` of the flow, radians.
///
/// Goes from 0 (share 1) through about 35° (share ½, n = 2.8) to 90° as the share vanishes.
pub fn daughter_angle_rad(flow_share: f32, exponent: f32) -> f32 {
    // A share of exactly 0 would divide by zero; such a daughter would not be grown anyway.
    let r = flow_share.clamp(1e-6, 1.0);
    let cos_theta = (1.0 + r.powf(4.0 / exponent) - (1.0 - r).powf(4.0 / exponent))
        / (2.0 * r.powf(2.0 / exponent));
    cos_theta.clamp(-1.0, 1.0).acos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_the_worked_examples_of_reference_md() {
        // REFERENCE.md: n = 2.8, r = 0.5 → both daughters 0.781·d at 34.9°;
        // r = 0.3 → 0.651·d at 46.9° and 0.880·d at 23.5°.
        let n = 2.8;
        assert!((daughter_diameter_mm(1.0, 0.5, n) - 0.781).abs() < 1e-3);
        assert!((daughter_angle_rad(0.5, n).to_degrees() - 34.9).abs() < 0.1);
        assert!((daughter_diameter_mm(1.0, 0.3, n) - 0.651).abs() < 1e-3);
        assert!((daughter_diameter_mm(1.0, 0.7, n) - 0.880).abs() < 1e-3);
        assert!((daughter_angle_rad(0.3, n).to_degrees() - 46.9).abs() < 0.1);
        assert!((daughter_angle_rad(0.7, n).to_degrees() - 23.5).abs() < 0.1);
    }

    #[test]
    fn angle_grows_as_the_share_shrinks() {
        let n = 2.8;
        let mut last = 0.0;
        for i in (1..=20).rev() {
            let a = daughter_angle_rad(i as f32 / 20.0, n);
            assert!(a >= last, "share {} gives {a} < {last}", i as f32 / 20.0);
            last = a;
        }
        assert!(daughter_angle_rad(1.0, n).abs() < 1e-3);
        assert!(daughter_angle_rad(1e-4, n) > 1.4);
    }
}
