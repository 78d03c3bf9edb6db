//! The `[camera]` section: a named lens preset or explicit intrinsics, resolution, fps, range.
//!
//! It resolves to the simulator's [`Camera`] (the `camera.json` form), checked by
//! [`Camera::check_limits`] (the ranges documented in `scenarios/README.md`, which a
//! `camera.json` given to `render --camera` or `track --camera` must keep too) and by
//! [`Camera::validate`].

use bronchosim::camera::{Camera, CameraError, CameraModel};
use serde::{Deserialize, Serialize};

use crate::error::Problem;

/// The presets `[camera] preset` accepts.
const PRESETS: &str = "bronchoscope";
/// The default resolution, the simulator's default camera (the bronchoscope preset at 256×256).
const DEFAULT_SIZE_PX: u32 = 256;

/// The `[camera]` section as written. Either `preset` (default `bronchoscope`) or explicit
/// intrinsics (`model`, `fx`, `fy`, `cx`, `cy`, `distortion` with the `width` and `height` they
/// are calibrated at); `width`/`height`, `fps`, `near_mm` and `far_mm` override either.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraSpec {
    /// A named lens: `bronchoscope`. Not with explicit intrinsics.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub preset: Option<String>,
    /// Distortion model of explicit intrinsics: `opencv` or `fisheye`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model: Option<CameraModel>,
    /// Focal length along u, pixels at `width`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fx: Option<f64>,
    /// Focal length along v, pixels at `height`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fy: Option<f64>,
    /// Principal point u, pixels (pixel centres at integers).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cx: Option<f64>,
    /// Principal point v, pixels.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cy: Option<f64>,
    /// Distortion coefficients: opencv `[k1, k2, p1, p2, k3]`, fisheye `[k1, k2, k3, k4]`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub distortion: Option<Vec<f64>>,
    /// Image width, pixels: a preset is scaled to it; explicit intrinsics are calibrated at it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub width: Option<u32>,
    /// Image height, pixels (given together with `width`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub height: Option<u32>,
    /// Frames per second (default 15, the real bronchoscope's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fps: Option<f64>,
    /// Near clipping distance, millimetres (default 0.1).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub near_mm: Option<f64>,
    /// Far clipping distance, millimetres (default 250).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub far_mm: Option<f64>,
}

fn out_of_range(field: &str, value: impl ToString, allowed: impl Into<String>) -> Problem {
    Problem::OutOfRange {
        field: format!("camera.{field}"),
        value: value.to_string(),
        allowed: allowed.into(),
    }
}

impl CameraSpec {
    /// Whether nothing is set (the bronchoscope preset at 256×256), so that writing can leave
    /// the section out.
    pub fn is_default(&self) -> bool {
        *self == CameraSpec::default()
    }

    /// Whether any explicit intrinsic is given.
    fn has_intrinsics(&self) -> bool {
        self.model.is_some()
            || self.fx.is_some()
            || self.fy.is_some()
            || self.cx.is_some()
            || self.cy.is_some()
            || self.distortion.is_some()
    }

    /// Checks the section and gives the camera it describes at its own resolution.
    pub fn resolve(&self) -> Result<Camera, Problem> {
        let size = match (self.width, self.height) {
            (Some(w), Some(h)) => Some((w, h)),
            (None, None) => None,
            (Some(_), None) | (None, Some(_)) => {
                let missing = if self.width.is_none() {
                    "width"
                } else {
                    "height"
                };
                return Err(Problem::MissingKey {
                    field: format!("camera.{missing}"),
                    hint: "give `width` and `height` together".to_owned(),
                });
            }
        };
        if let Some((w, h)) = size {
            // Checked before scaling, which needs a size; the same range as
            // `Camera::check_limits`.
            for (field, v) in [("width", w), ("height", h)] {
                if !Camera::SIDE_PX.contains(&v) {
                    return Err(out_of_range(
                        field,
                        v,
                        format!(
                            "{} to {} pixels",
                            Camera::SIDE_PX.start(),
                            Camera::SIDE_PX.end()
                        ),
                    ));
                }
            }
        }
        let mut camera = if self.has_intrinsics() {
            self.explicit(size)?
        } else {
            let preset = self.preset.as_deref().unwrap_or(PRESETS);
            if preset != "bronchoscope" {
                return Err(out_of_range("preset", format!("{preset:?}"), PRESETS));
            }
            let (w, h) = size.unwrap_or((DEFAULT_SIZE_PX, DEFAULT_SIZE_PX));
            scale(&Camera::bronchoscope_480(), w, h, "camera")?
        };
        if let Some(fps) = self.fps {
            camera.fps = fps;
        }
        if let Some(near_mm) = self.near_mm {
            camera.near_mm = near_mm;
        }
        if let Some(far_mm) = self.far_mm {
            camera.far_mm = far_mm;
        }
        // The ranges are the simulator's, shared with `camera.json` files.
        camera
            .check_limits()
            .map_err(|e| camera_problem("camera", e))?;
        if camera.far_mm <= camera.near_mm {
            let field = if self.far_mm.is_some() {
                "far_mm"
            } else {
                "near_mm"
            };
            return Err(out_of_range(
                field,
                if self.far_mm.is_some() {
                    camera.far_mm
                } else {
                    camera.near_mm
                },
                format!(
                    "near_mm below far_mm (here near {} mm, far {} mm)",
                    camera.near_mm, camera.far_mm
                ),
            ));
        }
        camera.validate().map_err(|e| camera_problem("camera", e))?;
        Ok(camera)
    }

    /// Explicit intrinsics: every one of them, and no preset.
    fn explicit(&self, size: Option<(u32, u32)>) -> Result<Camera, Problem> {
        if self.preset.is_some() {
            return Err(Problem::Conflict {
                field: "camera.preset".to_owned(),
                other: "camera.model".to_owned(),
                reason: "give a preset or explicit intrinsics, not both".to_owned(),
            });
        }
        let need = "explicit intrinsics need model, fx, fy, cx, cy, distortion, width and \
                    height (or use preset = \"bronchoscope\")";
        let missing = |field: &str| Problem::MissingKey {
            field: format!("camera.{field}"),
            hint: need.to_owned(),
        };
        let model = self.model.ok_or_else(|| missing("model"))?;
        let fx = self.fx.ok_or_else(|| missing("fx"))?;
        let fy = self.fy.ok_or_else(|| missing("fy"))?;
        let cx = self.cx.ok_or_else(|| missing("cx"))?;
        let cy = self.cy.ok_or_else(|| missing("cy"))?;
        let distortion = self
            .distortion
            .clone()
            .ok_or_else(|| missing("distortion"))?;
        let (width, height) = size.ok_or_else(|| missing("width"))?;
        if distortion.len() != model.distortion_len() || distortion.iter().any(|k| !k.is_finite()) {
            let allowed = match model {
                CameraModel::Opencv => "5 finite numbers [k1, k2, p1, p2, k3] for model opencv",
                CameraModel::Fisheye => "4 finite numbers [k1, k2, k3, k4] for model fisheye",
            };
            return Err(out_of_range(
                "distortion",
                format!("{distortion:?}"),
                allowed,
            ));
        }
        let preset = Camera::bronchoscope_480();
        let camera = Camera {
            model,
            width,
            height,
            fx,
            fy,
            cx,
            cy,
            distortion,
            fps: preset.fps,
            near_mm: preset.near_mm,
            far_mm: preset.far_mm,
        };
        camera
            .check_limits()
            .and_then(|()| camera.validate())
            .map_err(|e| camera_problem("camera", e))?;
        Ok(camera)
    }
}

/// A [`CameraError`] as a problem with the field `section.field` (`camera.distortion`).
pub(crate) fn camera_problem(section: &str, err: CameraError) -> Problem {
    match err {
        CameraError::InvalidField {
            field,
            value,
            allowed,
        } => Problem::OutOfRange {
            field: format!("{section}.{field}"),
            value,
            allowed,
        },
        other => Problem::WrongType {
            field: section.to_owned(),
            message: other.to_string(),
        },
    }
}

/// `camera` at `width` × `height`, with a scaling failure named after `section`'s size.
pub(crate) fn scale(
    camera: &Camera,
    width: u32,
    height: u32,
    section: &str,
) -> Result<Camera, Problem> {
    camera
        .scaled(width, height)
        .map_err(|e| camera_problem(section, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_the_bronchoscope_at_256() {
        let cam = CameraSpec::default().resolve().expect("default");
        assert_eq!((cam.width, cam.height), (256, 256));
        assert!((cam.fx - 440.0 * 256.0 / 480.0).abs() < 1e-9);
        assert!(
            (cam.cx - 127.5).abs() < 1e-9,
            "centre stays centred: {}",
            cam.cx
        );
        assert_eq!(cam.fps, 15.0);
    }

    #[test]
    fn explicit_intrinsics_need_all_fields() {
        let mut spec = CameraSpec {
            model: Some(CameraModel::Fisheye),
            fx: Some(90.0),
            fy: Some(90.0),
            cx: Some(127.5),
            cy: Some(127.5),
            distortion: Some(vec![0.0; 4]),
            width: Some(256),
            height: Some(256),
            ..CameraSpec::default()
        };
        let cam = spec.resolve().expect("complete");
        assert_eq!(cam.model, CameraModel::Fisheye);
        spec.distortion = Some(vec![0.0; 5]);
        assert!(
            matches!(spec.resolve(), Err(Problem::OutOfRange { field, .. }) if field == "camera.distortion")
        );
        spec.distortion = None;
        assert!(
            matches!(spec.resolve(), Err(Problem::MissingKey { field, .. }) if field == "camera.distortion")
        );
        spec.distortion = Some(vec![0.0; 4]);
        spec.preset = Some("bronchoscope".to_owned());
        assert!(
            matches!(spec.resolve(), Err(Problem::Conflict { field, .. }) if field == "camera.preset")
        );
    }

    #[test]
    fn overrides_are_checked() {
        let spec = CameraSpec {
            width: Some(320),
            ..CameraSpec::default()
        };
        assert!(
            matches!(spec.resolve(), Err(Problem::MissingKey { field, .. }) if field == "camera.height")
        );
        let spec = CameraSpec {
            near_mm: Some(300.0),
            ..CameraSpec::default()
        };
        assert!(
            matches!(spec.resolve(), Err(Problem::OutOfRange { field, .. }) if field == "camera.near_mm")
        );
        let spec = CameraSpec {
            fps: Some(0.0),
            ..CameraSpec::default()
        };
        assert!(
            matches!(spec.resolve(), Err(Problem::OutOfRange { field, .. }) if field == "camera.fps")
        );
        let spec = CameraSpec {
            preset: Some("endoscope".to_owned()),
            ..CameraSpec::default()
        };
        assert!(
            matches!(spec.resolve(), Err(Problem::OutOfRange { field, .. }) if field == "camera.preset")
        );
    }
}
