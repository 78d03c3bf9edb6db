//! Bronchoscope camera models: OpenCV radial-tangential and OpenCV fisheye (Kannala–Brandt).
//!
//! A [`Camera`] is plain data in the `camera.json` form. Projection math lives in [`Lens`], which
//! precomputes the edge of the lens's valid region once; `Camera::project`/`unproject` build a
//! lens per call and are meant for one-off use, so loops should call [`Camera::lens`] once.
//! [`RayTable`] holds one unit ray per pixel for the ray casters.
//!
//! Conventions (see `DESIGN.md`): camera frame = OpenCV (x right, y down, z along the optical
//! axis); pixel (0,0) has its centre at (0,0), u right, v down.
//!
//! # Valid region
//! Strong barrel distortion (the real bronchoscope has k2 = −0.32) makes the forward model fold
//! back: past some undistorted radius the distorted radius *decreases* again, so two directions
//! map to one pixel and pixels beyond the largest distorted radius are reached by no direction.
//! The valid region ends where the radial derivative first reaches zero (found once per lens by a
//! fine scan and bisection):
//! - [`Lens::project`] returns `None` for directions past that radius (or behind the camera);
//! - [`Lens::unproject`] returns `None` for pixels outside the image circle the fold leaves; with
//!   the default bronchoscope the image corners are such pixels, like the black corners of real
//!   bronchoscope video. Renderers leave those pixels empty.
//!
//! Both models are restricted to the forward hemisphere (z > 0), like OpenCV's.

use std::path::Path;

use glam::{DVec2, DVec3, Vec2, Vec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Which lens distortion model a camera uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CameraModel {
    /// OpenCV radial-tangential (`cv::projectPoints`): distortion `[k1, k2, p1, p2, k3]`.
    Opencv,
    /// OpenCV fisheye, Kannala–Brandt (`cv::fisheye::projectPoints`): distortion `[k1, k2, k3, k4]`.
    Fisheye,
}

impl CameraModel {
    /// How many distortion coefficients the model takes.
    pub fn distortion_len(self) -> usize {
        match self {
            CameraModel::Opencv => 5,
            CameraModel::Fisheye => 4,
        }
    }

    /// The model's name as written in `camera.json`.
    pub fn as_str(self) -> &'static str {
        match self {
            CameraModel::Opencv => "opencv",
            CameraModel::Fisheye => "fisheye",
        }
    }
}

/// A pinhole camera with lens distortion, in the `camera.json` form.
///
/// `fx, fy, cx, cy` are in pixels with OpenCV's pixel-centre convention; `distortion` holds the
/// model's coefficients (see [`CameraModel`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Camera {
    /// The distortion model.
    pub model: CameraModel,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length along u, pixels.
    pub fx: f64,
    /// Focal length along v, pixels.
    pub fy: f64,
    /// Principal point u, pixels (pixel centres at integers).
    pub cx: f64,
    /// Principal point v, pixels.
    pub cy: f64,
    /// Distortion coefficients: opencv `[k1, k2, p1, p2, k3]`, fisheye `[k1, k2, k3, k4]`.
    pub distortion: Vec<f64>,
    /// Frame rate, frames per second.
    pub fps: f64,
    /// Near clipping distance along the optical axis (z), millimetres.
    pub near_mm: f64,
    /// Far clipping distance along the optical axis (z), millimetres.
    pub far_mm: f64,
}

/// Why a camera is invalid or could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// A field is outside what is allowed.
    #[error("invalid camera field `{field}` = {value}: allowed {allowed}")]
    InvalidField {
        /// The `camera.json` field.
        field: &'static str,
        /// The rejected value, as written.
        value: String,
        /// What is allowed.
        allowed: String,
    },
    /// A field of a camera file is outside what is allowed ([`CameraError::InvalidField`] with
    /// the file it came from).
    #[error("invalid camera field `{field}` = {value}: allowed {allowed}: {path}")]
    InvalidFileField {
        /// The `camera.json` field.
        field: &'static str,
        /// The rejected value, as written.
        value: String,
        /// What is allowed.
        allowed: String,
        /// The file (or a label for in-memory text).
        path: String,
    },
    /// The JSON text does not have the `camera.json` form.
    #[error("camera JSON is malformed ({source}): {path}")]
    Json {
        /// The parser's error (names the field).
        source: serde_json::Error,
        /// The file (or a label for in-memory text).
        path: String,
    },
    /// The file could not be read or written.
    #[error("cannot {action} camera file ({source}): {path}")]
    Io {
        /// What was being done: `read` or `write`.
        action: &'static str,
        /// The underlying error.
        source: std::io::Error,
        /// The file.
        path: String,
    },
}

/// The three fields of view of a camera, radians, each the angle between the rays through two
/// opposite points of the image border (edge midpoints, or corners for the diagonal). Where such a
/// point lies outside the lens's valid region, the last valid point on the line from the principal
/// point towards it is used instead, so the diagonal of a camera with black corners is the
/// diameter of its image circle along the diagonal.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FieldOfView {
    /// Between the rays through the left and right edge midpoints (`u = -0.5`, `u = W - 0.5`).
    pub horizontal_rad: f64,
    /// Between the rays through the top and bottom edge midpoints.
    pub vertical_rad: f64,
    /// Between the rays through the top-left and bottom-right corners.
    pub diagonal_rad: f64,
}

impl Camera {
    /// The real bronchoscope calibration (SIRGLab `lung.yaml`, REFERENCE.md) at its native
    /// 480×480: fx = fy = 440, cx = cy = 239.5, OpenCV k1 = 0.024, k2 = −0.32, 15 fps.
    pub fn bronchoscope_480() -> Camera {
        Camera {
            model: CameraModel::Opencv,
            width: 480,
            height: 480,
            fx: 440.0,
            fy: 440.0,
            cx: 239.5,
            cy: 239.5,
            distortion: vec![0.024, -0.32, 0.0, 0.0, 0.0],
            fps: 15.0,
            // The scope sees the wall from contact; 0.1 mm keeps the ray start off the lens.
            near_mm: 0.1,
            // Longer than an adult trachea plus main bronchus: everything in the lumen is seen.
            far_mm: 250.0,
        }
    }

    /// The default camera: [`Camera::bronchoscope_480`] scaled to 256×256.
    pub fn default_bronchoscope() -> Camera {
        Self::bronchoscope_480().scaled_unchecked(256, 256)
    }

    /// The same lens at another resolution: focal lengths scale with the size and the principal
    /// point keeps its place on the sensor (`c' = (c + 0.5)·s − 0.5` in OpenCV's pixel-centre
    /// convention). Distortion acts on normalised coordinates and is unchanged.
    pub fn scaled(&self, width: u32, height: u32) -> Result<Camera, CameraError> {
        self.validate()?;
        let cam = self.scaled_unchecked(width, height);
        cam.validate()?;
        Ok(cam)
    }

    fn scaled_unchecked(&self, width: u32, height: u32) -> Camera {
        let sx = f64::from(width) / f64::from(self.width);
        let sy = f64::from(height) / f64::from(self.height);
        Camera {
            width,
            height,
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: (self.cx + 0.5) * sx - 0.5,
            cy: (self.cy + 0.5) * sy - 0.5,
            ..self.clone()
        }
    }

    /// Number of pixels, `width * height`.
    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// Checks every field: positive sizes and focal lengths, finite numbers, the model's number
    /// of distortion coefficients, positive fps, `0 < near_mm < far_mm`, and a lens whose valid
    /// region contains the principal point's neighbourhood.
    pub fn validate(&self) -> Result<(), CameraError> {
        let bad = |field: &'static str, value: String, allowed: &str| CameraError::InvalidField {
            field,
            value,
            allowed: allowed.to_owned(),
        };
        if self.width == 0 || self.width > 16384 {
            return Err(bad("width", self.width.to_string(), "1..=16384 pixels"));
        }
        if self.height == 0 || self.height > 16384 {
            return Err(bad("height", self.height.to_string(), "1..=16384 pixels"));
        }
        for (field, v) in [("fx", self.fx), ("fy", self.fy)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(field, v.to_string(), "a finite number > 0 (pixels)"));
            }
        }
        for (field, v) in [("cx", self.cx), ("cy", self.cy)] {
            if !v.is_finite() {
                return Err(bad(field, v.to_string(), "a finite number (pixels)"));
            }
        }
        let n = self.model.distortion_len();
        if self.distortion.len() != n {
            let allowed = match self.model {
                CameraModel::Opencv => "5 numbers [k1, k2, p1, p2, k3] for model \"opencv\"",
                CameraModel::Fisheye => "4 numbers [k1, k2, k3, k4] for model \"fisheye\"",
            };
            return Err(bad(
                "distortion",
                format!("{} numbers", self.distortion.len()),
                allowed,
            ));
        }
        if let Some(v) = self.distortion.iter().find(|v| !v.is_finite()) {
            return Err(bad("distortion", v.to_string(), "finite numbers"));
        }
        if !(self.fps.is_finite() && self.fps > 0.0) {
            return Err(bad("fps", self.fps.to_string(), "a finite number > 0"));
        }
        if !(self.near_mm.is_finite() && self.near_mm > 0.0) {
            return Err(bad(
                "near_mm",
                self.near_mm.to_string(),
                "a finite number > 0 (mm)",
            ));
        }
        if !(self.far_mm.is_finite() && self.far_mm > self.near_mm) {
            return Err(bad(
                "far_mm",
                self.far_mm.to_string(),
                &format!("a finite number > near_mm = {} (mm)", self.near_mm),
            ));
        }
        // A lens that folds almost at once would leave no image: demand at least ~5° of view.
        let lens = self.lens();
        if lens.max_undistorted_radius() < 0.09 {
            return Err(bad(
                "distortion",
                format!("{:?}", self.distortion),
                "coefficients whose radial map stays monotonic to at least 5° off axis",
            ));
        }
        Ok(())
    }

    /// Checks the ranges a camera given by a user must keep, beyond what [`Camera::validate`]
    /// needs for the math: the same for a scenario's `[camera]` section and a `camera.json`
    /// file, so a file cannot bring in what a scenario refuses. Sides [`Camera::SIDE_PX`],
    /// focal lengths above 0 up to [`Camera::MAX_FOCAL_PX`], the principal point inside the
    /// image (−0.5 to side − 0.5), fps above 0 up to [`Camera::MAX_FPS`], `near_mm` above 0 up
    /// to [`Camera::MAX_NEAR_MM`], `far_mm` above 0 up to [`Camera::MAX_FAR_MM`].
    pub fn check_limits(&self) -> Result<(), CameraError> {
        let bad = |field: &'static str, value: String, allowed: String| CameraError::InvalidField {
            field,
            value,
            allowed,
        };
        let (lo, hi) = (*Self::SIDE_PX.start(), *Self::SIDE_PX.end());
        for (field, v) in [("width", self.width), ("height", self.height)] {
            if !Self::SIDE_PX.contains(&v) {
                return Err(bad(field, v.to_string(), format!("{lo} to {hi} pixels")));
            }
        }
        // 1e300 written out in full would be 300 digits of noise in the message.
        let shown = |v: f64| {
            if v.is_finite() && v.abs() >= 1e9 {
                format!("{v:e}")
            } else {
                v.to_string()
            }
        };
        let positive = |field: &'static str, v: f64, hi: f64| {
            if v.is_finite() && v > 0.0 && v <= hi {
                Ok(())
            } else {
                Err(bad(field, shown(v), format!("above 0, up to {hi}")))
            }
        };
        positive("fx", self.fx, Self::MAX_FOCAL_PX)?;
        positive("fy", self.fy, Self::MAX_FOCAL_PX)?;
        for (field, c, side) in [("cx", self.cx, self.width), ("cy", self.cy, self.height)] {
            let hi = f64::from(side) - 0.5;
            if !(c.is_finite() && (-0.5..=hi).contains(&c)) {
                return Err(bad(
                    field,
                    shown(c),
                    format!("-0.5 to {hi} (inside the image)"),
                ));
            }
        }
        positive("fps", self.fps, Self::MAX_FPS)?;
        positive("near_mm", self.near_mm, Self::MAX_NEAR_MM)?;
        positive("far_mm", self.far_mm, Self::MAX_FAR_MM)?;
        Ok(())
    }

    /// Image sides a user's camera may have, pixels ([`Camera::check_limits`]).
    pub const SIDE_PX: std::ops::RangeInclusive<u32> = 16..=8192;
    /// Largest focal length, pixels ([`Camera::check_limits`]).
    pub const MAX_FOCAL_PX: f64 = 100_000.0;
    /// Largest frame rate, frames per second ([`Camera::check_limits`]).
    pub const MAX_FPS: f64 = 240.0;
    /// Largest near clipping distance, mm ([`Camera::check_limits`]).
    pub const MAX_NEAR_MM: f64 = 100.0;
    /// Largest far clipping distance, mm ([`Camera::check_limits`]).
    pub const MAX_FAR_MM: f64 = 10_000.0;

    /// Parses `camera.json` text and checks it ([`Camera::check_limits`], then
    /// [`Camera::validate`]); `path` names the source in every error.
    pub fn from_json_str(text: &str, path: &str) -> Result<Camera, CameraError> {
        let cam: Camera = serde_json::from_str(text).map_err(|source| CameraError::Json {
            source,
            path: path.to_owned(),
        })?;
        cam.check_limits()
            .and_then(|()| cam.validate())
            .map_err(|e| match e {
                CameraError::InvalidField {
                    field,
                    value,
                    allowed,
                } => CameraError::InvalidFileField {
                    field,
                    value,
                    allowed,
                    path: path.to_owned(),
                },
                other => other,
            })?;
        Ok(cam)
    }

    /// The `camera.json` text (pretty-printed).
    pub fn to_json_string(&self) -> String {
        // Serialising plain numbers, strings and a Vec cannot fail.
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// Reads and checks a `camera.json` file (see [`Camera::from_json_str`]).
    pub fn load(path: &Path) -> Result<Camera, CameraError> {
        let text = std::fs::read_to_string(path).map_err(|source| CameraError::Io {
            action: "read",
            source,
            path: path.display().to_string(),
        })?;
        Self::from_json_str(&text, &path.display().to_string())
    }

    /// Writes the `camera.json` file.
    pub fn save(&self, path: &Path) -> Result<(), CameraError> {
        std::fs::write(path, self.to_json_string() + "\n").map_err(|source| CameraError::Io {
            action: "write",
            source,
            path: path.display().to_string(),
        })
    }

    /// The projection math with the valid region precomputed. Missing distortion coefficients
    /// count as zero; an invalid camera (see [`Camera::validate`]) gives meaningless but
    /// panic-free results.
    pub fn lens(&self) -> Lens {
        Lens::new(self)
    }

    /// Projects a camera-frame point to pixel coordinates. See [`Lens::project`]; for many
    /// points call [`Camera::lens`] once.
    pub fn project(&self, p_camera: Vec3) -> Option<Vec2> {
        self.lens().project(p_camera)
    }

    /// The unit camera-frame ray through pixel `uv`. See [`Lens::unproject`]; for many pixels
    /// call [`Camera::lens`] once or use a [`RayTable`].
    pub fn unproject(&self, uv: Vec2) -> Option<Vec3> {
        self.lens().unproject(uv)
    }

    /// The horizontal, vertical and diagonal fields of view (see [`FieldOfView`]).
    pub fn fov_rad(&self) -> FieldOfView {
        let lens = self.lens();
        let w = f64::from(self.width);
        let h = f64::from(self.height);
        let c = DVec2::new(self.cx, self.cy);
        let angle =
            |a: DVec2, b: DVec2| match (lens.ray_toward_edge(c, a), lens.ray_toward_edge(c, b)) {
                (Some(ra), Some(rb)) => ra.dot(rb).clamp(-1.0, 1.0).acos(),
                _ => 0.0,
            };
        FieldOfView {
            horizontal_rad: angle(DVec2::new(-0.5, self.cy), DVec2::new(w - 0.5, self.cy)),
            vertical_rad: angle(DVec2::new(self.cx, -0.5), DVec2::new(self.cx, h - 0.5)),
            diagonal_rad: angle(DVec2::new(-0.5, -0.5), DVec2::new(w - 0.5, h - 0.5)),
        }
    }
}

/// A camera's projection math with the edge of its valid region precomputed (see the module
/// docs). Cheap to copy; build one with [`Camera::lens`] and reuse it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lens {
    model: CameraModel,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    /// opencv: `[k1, k2, p1, p2, k3]`; fisheye: `[k1, k2, k3, k4, 0]`.
    k: [f64; 5],
    /// Where the radial map stops being monotonic: the undistorted normalised radius `r = |(x, y)|
    /// / z` (opencv) or the angle θ off axis (fisheye).
    fold: f64,
    /// The distorted normalised radius at `fold`: the image circle's radius over the focal length.
    fold_distorted: f64,
}

/// Largest angle off axis either model accepts: a hair short of 90°, where z reaches 0.
const MAX_OFF_AXIS_RAD: f64 = std::f64::consts::FRAC_PI_2 - 1e-6;

impl Lens {
    fn new(cam: &Camera) -> Lens {
        let mut k = [0.0; 5];
        for (dst, src) in k.iter_mut().zip(&cam.distortion) {
            *dst = *src;
        }
        let mut lens = Lens {
            model: cam.model,
            fx: cam.fx,
            fy: cam.fy,
            cx: cam.cx,
            cy: cam.cy,
            k,
            fold: 0.0,
            fold_distorted: 0.0,
        };
        lens.fold = lens.find_fold();
        lens.fold_distorted = lens.radial(lens.fold);
        lens
    }

    /// The radial map `g(x)`: opencv `r·(1 + k1 r² + k2 r⁴ + k3 r⁶)`; fisheye
    /// `θ·(1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)`.
    fn radial(&self, x: f64) -> f64 {
        let s = x * x;
        match self.model {
            CameraModel::Opencv => {
                let [k1, k2, _, _, k3] = self.k;
                x * (1.0 + s * (k1 + s * (k2 + s * k3)))
            }
            CameraModel::Fisheye => {
                let [k1, k2, k3, k4, _] = self.k;
                x * (1.0 + s * (k1 + s * (k2 + s * (k3 + s * k4))))
            }
        }
    }

    /// `g'(x)`, the radial derivative.
    fn radial_derivative(&self, x: f64) -> f64 {
        let s = x * x;
        match self.model {
            CameraModel::Opencv => {
                let [k1, k2, _, _, k3] = self.k;
                1.0 + s * (3.0 * k1 + s * (5.0 * k2 + s * 7.0 * k3))
            }
            CameraModel::Fisheye => {
                let [k1, k2, k3, k4, _] = self.k;
                1.0 + s * (3.0 * k1 + s * (5.0 * k2 + s * (7.0 * k3 + s * 9.0 * k4)))
            }
        }
    }

    /// The radius (opencv) or angle (fisheye) that corresponds to an angle off axis.
    fn radius_for_angle(&self, angle_rad: f64) -> f64 {
        match self.model {
            CameraModel::Opencv => angle_rad.tan(),
            CameraModel::Fisheye => angle_rad,
        }
    }

    /// First zero of `g'` by a scan over the angle off axis (4096 steps up to ~90°) and
    /// bisection; `MAX_OFF_AXIS_RAD`'s radius where there is none. A distortion polynomial would
    /// need a dip narrower than 0.02° to slip between scan points.
    fn find_fold(&self) -> f64 {
        const STEPS: u32 = 4096;
        let mut prev = 0.0;
        for i in 1..=STEPS {
            let x = self.radius_for_angle(MAX_OFF_AXIS_RAD * f64::from(i) / f64::from(STEPS));
            let d = self.radial_derivative(x);
            if d.is_nan() || d <= 0.0 {
                let (mut lo, mut hi) = (prev, x);
                for _ in 0..200 {
                    let mid = 0.5 * (lo + hi);
                    if mid <= lo || mid >= hi {
                        break;
                    }
                    if self.radial_derivative(mid) > 0.0 {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                return lo;
            }
            prev = x;
        }
        self.radius_for_angle(MAX_OFF_AXIS_RAD)
    }

    /// The edge of the valid region: the largest undistorted normalised radius (opencv) or angle
    /// off axis in radians (fisheye) that projects.
    pub fn max_undistorted_radius(&self) -> f64 {
        self.fold
    }

    /// The largest angle off the optical axis that projects, radians.
    pub fn max_off_axis_rad(&self) -> f64 {
        match self.model {
            CameraModel::Opencv => self.fold.atan(),
            CameraModel::Fisheye => self.fold,
        }
    }

    /// Forward distortion of normalised coordinates `(x/z, y/z)` (opencv only).
    fn distort_opencv(&self, x: f64, y: f64) -> DVec2 {
        let [k1, k2, p1, p2, k3] = self.k;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        DVec2::new(
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        )
    }

    /// Jacobian `d(xd, yd)/d(x, y)` of [`Self::distort_opencv`], columns `(∂/∂x, ∂/∂y)`.
    fn distort_opencv_jacobian(&self, x: f64, y: f64) -> [[f64; 2]; 2] {
        let [k1, k2, p1, p2, k3] = self.k;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        // d(radial)/d(r2)
        let dradial = k1 + r2 * (2.0 * k2 + r2 * 3.0 * k3);
        let dxd_dx = radial + x * dradial * 2.0 * x + 2.0 * p1 * y + p2 * 6.0 * x;
        let dxd_dy = x * dradial * 2.0 * y + 2.0 * p1 * x + p2 * 2.0 * y;
        let dyd_dx = y * dradial * 2.0 * x + p1 * 2.0 * x + 2.0 * p2 * y;
        let dyd_dy = radial + y * dradial * 2.0 * y + p1 * 6.0 * y + 2.0 * p2 * x;
        [[dxd_dx, dyd_dx], [dxd_dy, dyd_dy]]
    }

    /// Projects a camera-frame point to pixel coordinates, exactly OpenCV's `projectPoints`
    /// (opencv model) or `fisheye::projectPoints` (fisheye model, no skew).
    ///
    /// Returns `None` behind the camera (z ≤ 0) and past the valid region (see the module docs).
    /// The result may lie outside the image; [`Lens::in_image`] tells.
    pub fn project_f64(&self, p_camera: DVec3) -> Option<DVec2> {
        if p_camera.z.is_nan() || p_camera.z <= 0.0 {
            return None;
        }
        let a = p_camera.x / p_camera.z;
        let b = p_camera.y / p_camera.z;
        let d = match self.model {
            CameraModel::Opencv => {
                if (a * a + b * b).sqrt() > self.fold {
                    return None;
                }
                self.distort_opencv(a, b)
            }
            CameraModel::Fisheye => {
                let r = (a * a + b * b).sqrt();
                let theta = r.atan();
                if theta > self.fold {
                    return None;
                }
                if r < 1e-12 {
                    // θd/r → 1 as r → 0.
                    DVec2::new(a, b)
                } else {
                    DVec2::new(a, b) * (self.radial(theta) / r)
                }
            }
        };
        let uv = DVec2::new(self.fx * d.x + self.cx, self.fy * d.y + self.cy);
        uv.is_finite().then_some(uv)
    }

    /// [`Lens::project_f64`] in f32.
    pub fn project(&self, p_camera: Vec3) -> Option<Vec2> {
        self.project_f64(p_camera.as_dvec3()).map(|uv| uv.as_vec2())
    }

    /// Solves `g(x) = target` on `[0, fold]` (g increases there): safeguarded Newton with a
    /// bisection fallback, to the last bits of f64.
    fn solve_radial(&self, target: f64) -> f64 {
        let (mut lo, mut hi) = (0.0, self.fold);
        // g(x) ≈ x near the axis and g(x) ≤ x for barrel lenses: start from the target itself.
        let mut x = target.clamp(lo, hi);
        for _ in 0..200 {
            let f = self.radial(x) - target;
            if f == 0.0 {
                return x;
            }
            if f > 0.0 {
                hi = x;
            } else {
                lo = x;
            }
            let d = self.radial_derivative(x);
            let newton = x - f / d;
            let next = if d > 0.0 && newton > lo && newton < hi {
                newton
            } else {
                0.5 * (lo + hi)
            };
            if next == x || hi - lo <= f64::EPSILON * hi {
                return next;
            }
            x = next;
        }
        x
    }

    /// The unit camera-frame ray whose projection is pixel `uv` (the iterative inverse of the
    /// distortion, converged to far below 1e-6 px). `None` outside the valid region (pixels past
    /// the image circle) or for non-finite input.
    pub fn unproject_f64(&self, uv: DVec2) -> Option<DVec3> {
        if !uv.is_finite() {
            return None;
        }
        let xd = (uv.x - self.cx) / self.fx;
        let yd = (uv.y - self.cy) / self.fy;
        let rd = (xd * xd + yd * yd).sqrt();
        match self.model {
            CameraModel::Fisheye => {
                if rd > self.fold_distorted {
                    return None;
                }
                let theta = self.solve_radial(rd);
                let (sin_t, cos_t) = theta.sin_cos();
                let (dx, dy) = if rd > 0.0 {
                    (xd / rd, yd / rd)
                } else {
                    (0.0, 0.0)
                };
                Some(DVec3::new(dx * sin_t, dy * sin_t, cos_t))
            }
            CameraModel::Opencv => {
                let [_, _, p1, p2, _] = self.k;
                let tangential = p1 != 0.0 || p2 != 0.0;
                if !tangential && rd > self.fold_distorted {
                    return None;
                }
                // Radial-only solution: exact when p1 = p2 = 0, the start point otherwise.
                let r = self.solve_radial(rd.min(self.fold_distorted));
                let scale = if rd > 0.0 { r / rd } else { 1.0 };
                let (mut x, mut y) = (xd * scale, yd * scale);
                if tangential {
                    let target = DVec2::new(xd, yd);
                    let mut converged = false;
                    for _ in 0..100 {
                        let res = self.distort_opencv(x, y) - target;
                        if res.length() <= 1e-15 {
                            converged = true;
                            break;
                        }
                        let [[a, c], [b, d]] = self.distort_opencv_jacobian(x, y);
                        let det = a * d - b * c;
                        if det.is_nan() || det <= 0.0 {
                            return None;
                        }
                        let step_x = (d * res.x - b * res.y) / det;
                        let step_y = (a * res.y - c * res.x) / det;
                        x -= step_x;
                        y -= step_y;
                        if (x * x + y * y).sqrt() > self.fold || !x.is_finite() || !y.is_finite() {
                            return None;
                        }
                        if step_x.abs() + step_y.abs() <= 1e-16 * (1.0 + x.abs() + y.abs()) {
                            converged = true;
                            break;
                        }
                    }
                    let res = self.distort_opencv(x, y) - target;
                    // Convergence is judged in pixels: 1e-9 px is far inside the 1e-6 px promise.
                    let res_px = DVec2::new(res.x * self.fx, res.y * self.fy).length();
                    let [[a, c], [b, d]] = self.distort_opencv_jacobian(x, y);
                    let folded = (a * d - b * c).is_nan() || a * d - b * c <= 0.0;
                    if !(converged || res_px < 1e-9) || res_px > 1e-7 || folded {
                        return None;
                    }
                }
                Some(DVec3::new(x, y, 1.0).normalize())
            }
        }
    }

    /// [`Lens::unproject_f64`] in f32.
    pub fn unproject(&self, uv: Vec2) -> Option<Vec3> {
        self.unproject_f64(uv.as_dvec2()).map(|d| d.as_vec3())
    }

    /// The ray toward `target`, or toward the last valid point on the segment from `centre`
    /// (assumed valid) to `target` when `target` is outside the valid region.
    fn ray_toward_edge(&self, centre: DVec2, target: DVec2) -> Option<DVec3> {
        if let Some(r) = self.unproject_f64(target) {
            return Some(r);
        }
        let (mut lo, mut hi) = (0.0f64, 1.0f64);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if self
                .unproject_f64(centre + (target - centre) * mid)
                .is_some()
            {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        self.unproject_f64(centre + (target - centre) * lo)
    }

    /// True when pixel coordinates lie on the image of a `width`×`height` camera (pixel areas
    /// span `[-0.5, size - 0.5)`).
    pub fn in_image(uv: Vec2, width: u32, height: u32) -> bool {
        uv.x >= -0.5 && uv.y >= -0.5 && uv.x < width as f32 - 0.5 && uv.y < height as f32 - 0.5
    }
}

/// One unit camera-frame ray per pixel (row-major, `v * width + u`), the renderers' precomputed
/// inverse of the lens. Pixels outside the lens's valid region hold `Vec3::ZERO`; every valid ray
/// has z > 0, so `dir.z > 0` is the validity test (also on a GPU, where this table can be
/// uploaded as-is as `vec3<f32>` triples or padded to `vec4`).
#[derive(Clone, Debug, PartialEq)]
pub struct RayTable {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Unit rays, camera frame; `Vec3::ZERO` where the pixel sees nothing.
    pub dirs_camera: Vec<Vec3>,
}

impl RayTable {
    /// Unprojects every pixel centre of `camera` (in parallel over rows; the result does not
    /// depend on the thread count).
    pub fn new(camera: &Camera) -> RayTable {
        let lens = camera.lens();
        let w = camera.width as usize;
        let rows: Vec<Vec<Vec3>> = (0..camera.height)
            .into_par_iter()
            .map(|v| {
                (0..w)
                    .map(|u| {
                        lens.unproject_f64(DVec2::new(u as f64, f64::from(v)))
                            .map_or(Vec3::ZERO, |d| d.as_vec3())
                    })
                    .collect()
            })
            .collect();
        RayTable {
            width: camera.width,
            height: camera.height,
            dirs_camera: rows.concat(),
        }
    }

    /// The ray of pixel `(u, v)`, `None` outside the image or the lens's valid region.
    pub fn ray(&self, u: u32, v: u32) -> Option<Vec3> {
        if u >= self.width || v >= self.height {
            return None;
        }
        let d = self.dirs_camera[v as usize * self.width as usize + u as usize];
        (d.z > 0.0).then_some(d)
    }

    /// How many pixels have a ray.
    pub fn valid_count(&self) -> usize {
        self.dirs_camera.iter().filter(|d| d.z > 0.0).count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fisheye_camera() -> Camera {
        Camera {
            model: CameraModel::Fisheye,
            width: 200,
            height: 160,
            fx: 90.0,
            fy: 92.0,
            cx: 99.0,
            cy: 80.5,
            distortion: vec![-0.02, 0.003, -0.001, 0.0002],
            fps: 30.0,
            near_mm: 0.1,
            far_mm: 200.0,
        }
    }

    fn tangential_camera() -> Camera {
        Camera {
            distortion: vec![0.024, -0.32, 0.0015, -0.001, 0.01],
            cx: 240.3,
            cy: 238.1,
            fy: 443.0,
            ..Camera::bronchoscope_480()
        }
    }

    /// Round trips every pixel centre (and a sub-pixel grid offset) through unproject then
    /// project; returns the worst error in pixels and how many pixels were valid.
    fn worst_round_trip(cam: &Camera) -> (f64, usize) {
        let lens = cam.lens();
        let mut worst = 0.0f64;
        let mut valid = 0;
        for v in 0..cam.height {
            for u in 0..cam.width {
                for off in [0.0, 0.37] {
                    let uv = DVec2::new(f64::from(u) + off, f64::from(v) + off);
                    if let Some(ray) = lens.unproject_f64(uv) {
                        valid += 1;
                        assert!((ray.length() - 1.0).abs() < 1e-12);
                        let back = lens.project_f64(ray * 7.5).expect("a valid ray projects");
                        worst = worst.max((back - uv).length());
                    }
                }
            }
        }
        (worst, valid)
    }

    #[test]
    fn round_trip_opencv_whole_image() {
        let cam = Camera::bronchoscope_480();
        let (worst, valid) = worst_round_trip(&cam);
        assert!(worst < 1e-6, "worst round trip {worst} px");
        // The inscribed circle is valid; the corners past the image circle are not.
        let total = 2 * cam.pixel_count();
        assert!(valid > total * 3 / 4 && valid < total, "{valid} of {total}");
    }

    #[test]
    fn round_trip_opencv_tangential_whole_image() {
        let (worst, valid) = worst_round_trip(&tangential_camera());
        assert!(worst < 1e-6, "worst round trip {worst} px");
        assert!(valid > 0);
    }

    #[test]
    fn round_trip_fisheye_whole_image() {
        let cam = fisheye_camera();
        let (worst, valid) = worst_round_trip(&cam);
        assert!(worst < 1e-6, "worst round trip {worst} px");
        assert_eq!(
            valid,
            2 * cam.pixel_count(),
            "this fisheye has no fold in view"
        );
    }

    #[test]
    fn round_trip_f32_api_within_1e4_px() {
        for cam in [Camera::default_bronchoscope(), fisheye_camera()] {
            let lens = cam.lens();
            for v in (0..cam.height).step_by(3) {
                for u in 0..cam.width {
                    let uv = Vec2::new(u as f32, v as f32);
                    if let Some(ray) = lens.unproject(uv) {
                        let back = lens.project(ray).expect("projects");
                        assert!((back - uv).length() < 1e-4, "{uv} -> {back}");
                    }
                }
            }
        }
    }

    /// OpenCV's documented equations (`cv::projectPoints`), evaluated by hand for one point of
    /// `tangential_camera` (k1 0.024, k2 −0.32, p1 0.0015, p2 −0.001, k3 0.01, fx 440, fy 443,
    /// cx 240.3, cy 238.1): x' = X/Z = 0.2, y' = −0.1, r² = 0.05;
    /// radial = 1 + 0.024·0.05 − 0.32·0.05² + 0.01·0.05³ = 1.00040125;
    /// x'' = 0.2·radial + 2·p1·x'y' + p2(r² + 2x'²) = 0.20008025 − 0.00006 − 0.00013 = 0.19989025;
    /// y'' = −0.1·radial + p1(r² + 2y'²) + 2·p2·x'y' = −0.100040125 + 0.000105 + 0.00004
    ///     = −0.099895125;
    /// u = 440·x'' + 240.3 = 328.25171, v = 443·y'' + 238.1 = 193.846459625.
    #[test]
    fn opencv_matches_hand_computed_point() {
        let cam = tangential_camera();
        let uv = cam
            .lens()
            .project_f64(DVec3::new(0.4, -0.2, 2.0))
            .expect("in view");
        assert!((uv.x - 328.251_71).abs() < 1e-9, "{}", uv.x);
        assert!((uv.y - 193.846_459_625).abs() < 1e-9, "{}", uv.y);
    }

    /// OpenCV fisheye's documented equations by hand: a = 0.5, b = 0.25, r = √0.3125 =
    /// 0.5590169944, θ = atan r = 0.5097396; θd = θ(1 + k1θ² + k2θ⁴ + k3θ⁶ + k4θ⁸) with the
    /// coefficients of `fisheye_camera`; x' = (θd/r)·a; u = fx·x' + cx.
    #[test]
    fn fisheye_matches_hand_computed_point() {
        let cam = fisheye_camera();
        let r = 0.3125f64.sqrt();
        let theta = r.atan();
        let t2 = theta * theta;
        let theta_d =
            theta * (1.0 - 0.02 * t2 + 0.003 * t2 * t2 - 0.001 * t2.powi(3) + 0.0002 * t2.powi(4));
        let expected_u = 90.0 * theta_d / r * 0.5 + 99.0;
        let expected_v = 92.0 * theta_d / r * 0.25 + 80.5;
        // And against literal numbers computed by hand: θ = 0.50973968, θd = 0.50718549.
        assert!((theta - 0.509_739_68).abs() < 1e-7);
        assert!((theta_d - 0.507_185_49).abs() < 1e-7, "{theta_d}");
        let uv = cam
            .lens()
            .project_f64(DVec3::new(1.0, 0.5, 2.0))
            .expect("in view");
        assert!((uv.x - expected_u).abs() < 1e-9 && (uv.y - expected_v).abs() < 1e-9);
        assert!((uv.x - 139.827_644).abs() < 1e-5, "{}", uv.x);
        assert!((uv.y - 101.367_463).abs() < 1e-5, "{}", uv.y);
    }

    #[test]
    fn default_bronchoscope_fold_and_fov() {
        let cam = Camera::default_bronchoscope();
        assert_eq!((cam.width, cam.height), (256, 256));
        assert!((cam.cx - 127.5).abs() < 1e-12 && (cam.cy - 127.5).abs() < 1e-12);
        assert!((cam.fx - 440.0 * 256.0 / 480.0).abs() < 1e-9);
        let lens = cam.lens();
        // g'(r) = 1 + 3k1 r² + 5k2 r⁴ = 0 → r² = (0.072 + √(0.072² + 6.4)) / 3.2 = 0.813498.
        let r_fold = ((0.072 + (0.072f64 * 0.072 + 6.4).sqrt()) / 3.2).sqrt();
        assert!((lens.max_undistorted_radius() - r_fold).abs() < 1e-9);
        // Beyond the fold the forward model is rejected; just inside it projects.
        assert!(
            lens.project_f64(DVec3::new(r_fold * 1.001, 0.0, 1.0))
                .is_none()
        );
        assert!(
            lens.project_f64(DVec3::new(r_fold * 0.999, 0.0, 1.0))
                .is_some()
        );
        assert!(lens.project_f64(DVec3::new(0.0, 0.0, -1.0)).is_none());
        // Corner pixels are past the image circle; the centre and edge midpoints are not.
        assert!(cam.unproject(Vec2::new(0.0, 0.0)).is_none());
        assert!(cam.unproject(Vec2::new(0.0, 127.5)).is_some());
        let fov = cam.fov_rad();
        // Edge midpoint at 128 px / 234.67 px = 0.54545 distorted → r = 0.55878 → 29.19° each side.
        assert!(
            (fov.horizontal_rad.to_degrees() - 58.38).abs() < 0.05,
            "{fov:?}"
        );
        assert!((fov.vertical_rad - fov.horizontal_rad).abs() < 1e-9);
        // The diagonal is clipped at the fold: 2·atan(r_fold).
        assert!(
            (fov.diagonal_rad - 2.0 * r_fold.atan()).abs() < 1e-6,
            "{fov:?}"
        );
    }

    #[test]
    fn scaling_keeps_the_lens() {
        let big = Camera::bronchoscope_480();
        let small = big.scaled(32, 32).expect("valid");
        let p = DVec3::new(0.3, -0.2, 1.0);
        let a = big.lens().project_f64(p).expect("in view");
        let b = small.lens().project_f64(p).expect("in view");
        // Same point on the sensor: (u + 0.5) / width is invariant.
        assert!(((a.x + 0.5) / 480.0 - (b.x + 0.5) / 32.0).abs() < 1e-12);
        assert!(((a.y + 0.5) / 480.0 - (b.y + 0.5) / 32.0).abs() < 1e-12);
        assert!(big.scaled(0, 32).is_err());
    }

    #[test]
    fn json_round_trip_and_validation() {
        let cam = Camera::default_bronchoscope();
        let text = cam.to_json_string();
        assert!(text.contains("\"model\": \"opencv\""));
        let back = Camera::from_json_str(&text, "mem").expect("valid");
        assert_eq!(back, cam);

        let fisheye = r#"{"model": "fisheye", "width": 64, "height": 48, "fx": 30, "fy": 30,
            "cx": 31.5, "cy": 23.5, "distortion": [0.1, 0, 0, 0], "fps": 15, "near_mm": 0.5,
            "far_mm": 100}"#;
        assert_eq!(
            Camera::from_json_str(fisheye, "mem").expect("valid").model,
            CameraModel::Fisheye
        );

        let cases = [
            ("\"width\": 64", "\"width\": 0", "width"),
            ("[0.1, 0, 0, 0]", "[0.1, 0, 0]", "distortion"),
            ("\"far_mm\": 100", "\"far_mm\": 0.2", "far_mm"),
            ("\"fx\": 30", "\"fx\": -30", "fx"),
            ("\"fps\": 15", "\"fps\": 0", "fps"),
            ("\"near_mm\": 0.5", "\"near_mm\": 0", "near_mm"),
            // What a scenario's [camera] refuses, a file may not bring in either.
            ("\"cx\": 31.5", "\"cx\": 1000", "cx"),
            ("\"fx\": 30", "\"fx\": 1e300", "fx"),
            ("\"far_mm\": 100", "\"far_mm\": 1e30", "far_mm"),
            ("\"fps\": 15", "\"fps\": 1e9", "fps"),
            ("\"width\": 64", "\"width\": 8", "width"),
        ];
        for (from, to, field) in cases {
            let text = fisheye.replace(from, to);
            let err = Camera::from_json_str(&text, "cam.json").expect_err(field);
            let msg = err.to_string();
            assert!(
                msg.contains(&format!("`{field}`")) && msg.ends_with(": cam.json"),
                "{msg}"
            );
        }
        let missing = Path::new("/nonexistent/camera.json");
        let msg = Camera::load(missing).expect_err("missing").to_string();
        assert!(
            msg.starts_with("cannot read camera file (")
                && msg.ends_with("/nonexistent/camera.json"),
            "{msg}"
        );
        let err = Camera::from_json_str(&fisheye.replace("fisheye", "pinhole"), "cam.json")
            .expect_err("unknown model");
        assert!(err.to_string().contains("cam.json"), "{err}");
        let err = Camera::from_json_str(&fisheye.replace("\"fps\"", "\"fpx\""), "c.json")
            .expect_err("unknown field");
        assert!(err.to_string().contains("fpx"), "{err}");
    }

    #[test]
    fn ray_table_matches_unproject() {
        let cam = Camera::default_bronchoscope()
            .scaled(32, 32)
            .expect("valid");
        let table = RayTable::new(&cam);
        assert_eq!(table.dirs_camera.len(), 32 * 32);
        for v in 0..32 {
            for u in 0..32 {
                let expected = cam.unproject(Vec2::new(u as f32, v as f32));
                assert_eq!(table.ray(u, v), expected);
            }
        }
        assert!(table.valid_count() < 32 * 32);
        assert!(table.ray(32, 0).is_none());
    }
}
