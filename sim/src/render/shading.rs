//! Bronchoscope shading: one plain parameter struct and small pure functions, written so that a
//! WGSL shader can mirror them line by line (f32 only, no lookup tables beyond the texture). The
//! one exception is the last step on the CPU: [`encode_srgb8`] finds the nearest 8-bit code of
//! the tone and sRGB curves by table instead of evaluating them in f32 (a `powf` and an `expf`
//! per channel held 13 % of the generator's CPU time).
//!
//! Per pixel, for a hit at distance `d` (mm) along the unit ray `dir_camera`:
//! 1. `albedo = mucosa_albedo(texture sample, cartilage_ring(..), appearance)`;
//! 2. `radiance = wet_mucosa(albedo, wetness, cos_incidence, d, appearance)` — the light is a
//!    point at the lens (co-located), so the incidence and view angles coincide and fall off as
//!    `1/d²`;
//! 3. `radiance *= vignetting(dir_camera.z, appearance)`;
//! 4. `rgb8 = round(255 · linear_to_srgb(tone_map(radiance, appearance.exposure)))`.

use glam::Vec3;
use serde::{Deserialize, Serialize};

use super::RenderError;

/// Everything that sets how the wall looks, in one plain struct (all `f32`, colours linear RGB).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Appearance {
    /// Point-light intensity at the tip: radiance of a white wall facing the lens at distance d
    /// is `light_power / d²` (d in mm) before exposure.
    pub light_power: f32,
    /// Peak specular reflectance of the wet layer (Blinn–Phong, relative to diffuse).
    pub specular_strength: f32,
    /// Blinn–Phong exponent: large for a thin water film's sharp highlights.
    pub specular_shininess: f32,
    /// Exposure: the tone curve is `1 − exp(−exposure · radiance)`.
    pub exposure: f32,
    /// Vignetting strength in `[0, 1]`: radiance × `1 − vignetting·(1 − cos⁴θ)` at θ off axis.
    pub vignetting: f32,
    /// Pale-pink mucosa, linear RGB.
    pub mucosa_rgb: [f32; 3],
    /// The redder end of the mottled base variation, linear RGB.
    pub mucosa_dark_rgb: [f32; 3],
    /// How much of the mottle shows, `[0, 1]`.
    pub mottle: f32,
    /// Mucosa over cartilage rings, paler, linear RGB.
    pub cartilage_rgb: [f32; 3],
    /// Subepithelial vessels, dark red, linear RGB.
    pub vessel_rgb: [f32; 3],
    /// Opacity of the large vessels, `[0, 1]`.
    pub vessel_strength: f32,
    /// Opacity of the capillaries, `[0, 1]`.
    pub capillary_strength: f32,
    /// Cartilage ring pitch along the airway, mm (trachea: ≈ 110 mm / 18 rings).
    pub ring_pitch_mm: f32,
    /// Share of the pitch a ring covers, `(0, 1)`.
    pub ring_width: f32,
}

impl Default for Appearance {
    fn default() -> Self {
        Self {
            // A white wall 10 mm away facing the lens: radiance 3 → tone 0.95 at exposure 1; the
            // mucosa there is bright but not clipped, and a lumen 40 mm away is dark.
            light_power: 300.0,
            specular_strength: 0.9,
            specular_shininess: 60.0,
            exposure: 1.0,
            vignetting: 0.5,
            // sRGB ≈ (229, 137, 118), (201, 94, 79), (237, 180, 160), (137, 40, 40).
            mucosa_rgb: [0.78, 0.25, 0.18],
            mucosa_dark_rgb: [0.58, 0.11, 0.08],
            mottle: 0.6,
            cartilage_rgb: [0.85, 0.46, 0.35],
            vessel_rgb: [0.25, 0.021, 0.021],
            vessel_strength: 0.75,
            capillary_strength: 0.45,
            ring_pitch_mm: 6.0,
            ring_width: 0.55,
        }
    }
}

impl Appearance {
    /// Checks that every number is finite and in its range (named in the error).
    pub fn validate(&self) -> Result<(), RenderError> {
        let bad = |field: &'static str, v: f32, allowed: &str| RenderError::InvalidParam {
            field,
            value: v.to_string(),
            allowed: allowed.to_owned(),
        };
        let positive = [
            ("light_power", self.light_power),
            ("specular_shininess", self.specular_shininess),
            ("exposure", self.exposure),
            ("ring_pitch_mm", self.ring_pitch_mm),
        ];
        for (field, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(field, v, "a finite number > 0"));
            }
        }
        if !(self.specular_strength.is_finite() && self.specular_strength >= 0.0) {
            return Err(bad(
                "specular_strength",
                self.specular_strength,
                "a finite number ≥ 0",
            ));
        }
        let unit = [
            ("vignetting", self.vignetting),
            ("mottle", self.mottle),
            ("vessel_strength", self.vessel_strength),
            ("capillary_strength", self.capillary_strength),
        ];
        for (field, v) in unit {
            if !(0.0..=1.0).contains(&v) {
                return Err(bad(field, v, "0 to 1"));
            }
        }
        if !(self.ring_width > 0.0 && self.ring_width < 1.0) {
            return Err(bad(
                "ring_width",
                self.ring_width,
                "strictly between 0 and 1",
            ));
        }
        let colours = [
            ("mucosa_rgb", self.mucosa_rgb),
            ("mucosa_dark_rgb", self.mucosa_dark_rgb),
            ("cartilage_rgb", self.cartilage_rgb),
            ("vessel_rgb", self.vessel_rgb),
        ];
        for (field, c) in colours {
            if let Some(&v) = c.iter().find(|v| !(0.0..=1.0).contains(*v)) {
                return Err(bad(field, v, "linear RGB components from 0 to 1"));
            }
        }
        Ok(())
    }
}

/// GLSL's `smoothstep`.
pub fn smoothstep(edge0: f32, edge1: f32, x: f32) -> f32 {
    let t = ((x - edge0) / (edge1 - edge0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

fn mix3(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

/// How much cartilage ring shows at `along_mm` on a wall whose outward world normal is
/// `normal_world`, for a branch with ring strength `strength` (0 = none, 1 = trachea).
///
/// Ring `k` is centred at `along_mm = (k + ½)·ring_pitch_mm`, where `mesh::build` puts its
/// cartilage ridges (with the same default pitch), so pale bands and ridges coincide. Rings are
/// C-shaped: they leave out the membranous posterior wall, where the outward normal points
/// posterior (LPS +y).
pub fn cartilage_ring(along_mm: f32, normal_world: Vec3, strength: f32, app: &Appearance) -> f32 {
    if strength <= 0.0 {
        return 0.0;
    }
    let x = along_mm / app.ring_pitch_mm;
    let phase = x - x.floor();
    // Distance (in pitches) from the ring's centre line at phase ½.
    let half = 0.5 * app.ring_width;
    let d = (phase - 0.5).abs();
    let soft = 0.12;
    let band = 1.0 - smoothstep(half - soft, half + soft, d);
    let membranous = smoothstep(0.35, 0.75, normal_world.y);
    strength * band * (1.0 - membranous)
}

/// The wall's linear-RGB albedo from the texture pattern `[base, vessels, capillaries,
/// wetness]` and the ring amount.
pub fn mucosa_albedo(pattern: [f32; 4], ring: f32, app: &Appearance) -> [f32; 3] {
    let [base, vessels, capillaries, _] = pattern;
    let mut c = mix3(app.mucosa_rgb, app.mucosa_dark_rgb, app.mottle * base);
    c = mix3(c, app.cartilage_rgb, ring);
    // Vessels show less through cartilage.
    let cover = 1.0 - 0.6 * ring;
    let v = (app.vessel_strength * vessels).max(app.capillary_strength * capillaries) * cover;
    mix3(c, app.vessel_rgb, v)
}

/// Radiance of a wet mucosa point (linear RGB, before exposure): Lambertian diffuse plus a sharp
/// Blinn–Phong lobe. With the light at the lens the half vector is the view vector, so both terms
/// depend only on `cos_incidence = n·v`; the lobe's strength follows the wetness pattern.
pub fn wet_mucosa(
    albedo: [f32; 3],
    wetness: f32,
    cos_incidence: f32,
    distance_mm: f32,
    app: &Appearance,
) -> [f32; 3] {
    let c = cos_incidence.clamp(0.0, 1.0);
    // Keep a hair of distance so a ray starting on the wall cannot divide by zero.
    let d2 = (distance_mm * distance_mm).max(1e-4);
    let irradiance = app.light_power / d2;
    let spec = app.specular_strength * (0.25 + 0.75 * wetness) * c.powf(app.specular_shininess);
    [
        (albedo[0] * c + spec) * irradiance,
        (albedo[1] * c + spec) * irradiance,
        (albedo[2] * c + spec) * irradiance,
    ]
}

/// Vignetting factor for a ray whose camera-frame direction has z component `cos_theta`
/// (`cos θ` off axis): `1 − vignetting·(1 − cos⁴θ)`.
pub fn vignetting(cos_theta: f32, app: &Appearance) -> f32 {
    let c2 = cos_theta * cos_theta;
    1.0 - app.vignetting * (1.0 - c2 * c2)
}

/// The exposure curve, `1 − exp(−exposure · radiance)`: linear for dim walls, a soft shoulder
/// instead of hard clipping near the tip.
pub fn tone_map(radiance: f32, exposure: f32) -> f32 {
    1.0 - (-exposure * radiance.max(0.0)).exp()
}

/// The sRGB transfer function (IEC 61966-2-1) of a linear value in `[0, 1]`.
pub fn linear_to_srgb(x: f32) -> f32 {
    let x = x.clamp(0.0, 1.0);
    if x <= 0.003_130_8 {
        12.92 * x
    } else {
        1.055 * x.powf(1.0 / 2.4) - 0.055
    }
}

pub use super::srgb8::encode_srgb8;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_appearance_is_valid_and_checked() {
        Appearance::default().validate().expect("valid");
        let bad = Appearance {
            vignetting: 1.5,
            ..Appearance::default()
        };
        assert!(
            bad.validate()
                .expect_err("invalid")
                .to_string()
                .contains("vignetting")
        );
        let bad = Appearance {
            exposure: f32::NAN,
            ..Appearance::default()
        };
        assert!(bad.validate().is_err());
    }

    #[test]
    fn light_falls_off_with_distance_and_angle() {
        let app = Appearance::default();
        let near = wet_mucosa([0.8, 0.4, 0.3], 0.0, 0.5, 10.0, &app);
        let far = wet_mucosa([0.8, 0.4, 0.3], 0.0, 0.5, 20.0, &app);
        assert!((near[0] / far[0] - 4.0).abs() < 1e-4, "inverse square");
        let grazing = wet_mucosa([0.8, 0.4, 0.3], 0.0, 0.1, 10.0, &app);
        assert!(grazing[0] < near[0]);
        // The highlight is sharp: strong face-on, gone at 30°.
        let face_on = wet_mucosa([0.0; 3], 1.0, 1.0, 10.0, &app);
        let off = wet_mucosa([0.0; 3], 1.0, 30f32.to_radians().cos(), 10.0, &app);
        assert!(face_on[0] > 100.0 * off[0]);
    }

    #[test]
    fn srgb_and_tone_curve() {
        assert_eq!(linear_to_srgb(0.0), 0.0);
        assert!((linear_to_srgb(1.0) - 1.0).abs() < 1e-6);
        // sRGB(0.5) = 0.7354.
        assert!((linear_to_srgb(0.5) - 0.735_357).abs() < 1e-5);
        assert_eq!(
            encode_srgb8([0.0, 1e9, f32::NAN.max(0.0)], 1.0),
            [0, 255, 0]
        );
        assert!(tone_map(1.0, 1.0) > tone_map(0.5, 1.0));
    }

    #[test]
    fn rings_skip_the_posterior_wall() {
        let app = Appearance::default();
        let anterior = Vec3::new(0.0, -1.0, 0.0);
        let posterior = Vec3::new(0.0, 1.0, 0.0);
        // Ring centres at (k + ½)·pitch.
        let centre = 2.5 * app.ring_pitch_mm;
        assert!(cartilage_ring(centre, anterior, 1.0, &app) > 0.99);
        assert!(cartilage_ring(centre, posterior, 1.0, &app) < 1e-6);
        // Between rings there is none.
        let gap = centre + 0.5 * app.ring_pitch_mm;
        assert!(cartilage_ring(gap, anterior, 1.0, &app) < 0.05);
        assert_eq!(cartilage_ring(centre, anterior, 0.0, &app), 0.0);
    }

    #[test]
    fn vignetting_darkens_the_rim_only() {
        let app = Appearance::default();
        assert_eq!(vignetting(1.0, &app), 1.0);
        assert!(vignetting(0.7, &app) < 0.9);
    }
}
