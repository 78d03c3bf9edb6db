//! Camera poses (`world_from_camera`) and the TUM trajectory format that evo reads.

use std::fmt::Write as _;
use std::path::Path;

use glam::{Quat, Vec3};

/// A rigid transform `world_from_camera`: `p_world = rotation * p_camera + translation_mm`.
///
/// The camera frame is OpenCV's (x right, y down, z along the optical axis).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Rotation from camera to world axes (unit quaternion).
    pub rotation: Quat,
    /// Camera centre in the world frame, millimetres.
    pub translation_mm: Vec3,
}

impl Default for Pose {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Pose {
    /// The camera at the world origin, looking along world +z.
    pub const IDENTITY: Pose = Pose {
        rotation: Quat::IDENTITY,
        translation_mm: Vec3::ZERO,
    };

    /// A pose from its parts; the rotation is renormalised.
    pub fn new(rotation: Quat, translation_mm: Vec3) -> Self {
        Self {
            rotation: rotation.normalize(),
            translation_mm,
        }
    }

    /// A camera at `eye_mm` whose optical axis (camera +z) points along `forward` and whose image
    /// "down" (camera +y) is as close to `down` as the forward axis allows.
    /// Returns `None` when `forward` is zero or parallel to `down`.
    pub fn looking(eye_mm: Vec3, forward: Vec3, down: Vec3) -> Option<Self> {
        let z = forward.try_normalize()?;
        let x = down.cross(z).try_normalize()?;
        let y = z.cross(x);
        let rotation = Quat::from_mat3(&glam::Mat3::from_cols(x, y, z));
        Some(Self::new(rotation, eye_mm))
    }

    /// Maps a point from the camera frame to the world frame.
    pub fn transform_point(&self, p_camera: Vec3) -> Vec3 {
        self.rotation * p_camera + self.translation_mm
    }

    /// Maps a direction from the camera frame to the world frame.
    pub fn transform_vector(&self, v_camera: Vec3) -> Vec3 {
        self.rotation * v_camera
    }

    /// The inverse transform, `camera_from_world`.
    pub fn inverse(&self) -> Pose {
        let inv = self.rotation.conjugate();
        Pose {
            rotation: inv,
            translation_mm: -(inv * self.translation_mm),
        }
    }

    /// Composition `self * other` (apply `other` first).
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose {
            rotation: (self.rotation * other.rotation).normalize(),
            translation_mm: self.transform_point(other.translation_mm),
        }
    }

    /// The optical axis (camera +z) in world coordinates.
    pub fn forward(&self) -> Vec3 {
        self.rotation * Vec3::Z
    }

    /// Rotation angle between two poses' orientations, radians in `[0, π]`.
    pub fn angle_to(&self, other: &Pose) -> f32 {
        let d = (self.rotation.conjugate() * other.rotation).normalize();
        2.0 * d.w.abs().clamp(-1.0, 1.0).acos()
    }
}

/// Why a pose or trajectory could not be read.
#[derive(Debug, thiserror::Error)]
pub enum PoseError {
    /// The text is not seven finite numbers `tx ty tz qx qy qz qw`.
    #[error("pose {got:?}: {reason}")]
    Malformed {
        /// What was given.
        got: String,
        /// Which value is wrong and why (not a number, not finite), or how many there were.
        reason: String,
    },
    /// The quaternion is not unit length (|q| must be within 1e-3 of 1).
    #[error("pose quaternion is not unit length (|q| = {norm}); normalise it first")]
    NotUnit {
        /// Its norm.
        norm: f32,
    },
    /// A TUM line is malformed, holds a value that is not allowed, or is out of time order.
    #[error("line {line}: {reason}: {path}")]
    TumLine {
        /// 1-based line number.
        line: usize,
        /// What is wrong with the line and what is allowed.
        reason: String,
        /// The file.
        path: String,
    },
    /// The file could not be read or written.
    #[error("{source}: {path}")]
    Io {
        /// The underlying error.
        source: std::io::Error,
        /// The file.
        path: String,
    },
}

/// `tx ty tz qx qy qz qw` as seven finite f32; the error names the value that is not one.
fn parse_seven(text: &str) -> Result<[f32; 7], String> {
    let words: Vec<&str> = text.split_whitespace().collect();
    if words.len() != 7 {
        return Err(format!(
            "expected seven numbers \"tx ty tz qx qy qz qw\" (mm, unit quaternion), got {}",
            words.len()
        ));
    }
    let mut out = [0f32; 7];
    for ((v, word), name) in out.iter_mut().zip(&words).zip(&TUM_FIELDS[1..]) {
        *v = word
            .parse()
            .map_err(|_| format!("{name} = {word:?} is not a number"))?;
        if !v.is_finite() {
            return Err(format!(
                "{name} = {word} is not finite (allowed: finite numbers)"
            ));
        }
    }
    Ok(out)
}

impl std::str::FromStr for Pose {
    type Err = PoseError;

    /// Parses `"tx ty tz qx qy qz qw"` (mm; unit quaternion, the TUM order).
    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let v = parse_seven(text).map_err(|reason| PoseError::Malformed {
            got: text.to_owned(),
            reason,
        })?;
        let q = Quat::from_xyzw(v[3], v[4], v[5], v[6]);
        let norm = q.length();
        if (norm - 1.0).abs() > 1e-3 {
            return Err(PoseError::NotUnit { norm });
        }
        Ok(Pose::new(q, Vec3::new(v[0], v[1], v[2])))
    }
}

/// One timestamped pose of a trajectory.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StampedPose {
    /// Time, seconds.
    pub t_s: f64,
    /// The pose, `world_from_camera`.
    pub pose: Pose,
}

/// Formats a trajectory as TUM text (`t tx ty tz qx qy qz qw`, seconds and mm), as evo reads it.
pub fn to_tum(trajectory: &[StampedPose]) -> String {
    let mut s = String::with_capacity(trajectory.len() * 96);
    for sp in trajectory {
        let p = sp.pose.translation_mm;
        let q = sp.pose.rotation;
        // `{}` on f32 prints the shortest text that reads back to the same f32: exact round trips.
        let _ = writeln!(
            s,
            "{:.6} {} {} {} {} {} {} {}",
            sp.t_s, p.x, p.y, p.z, q.x, q.y, q.z, q.w
        );
    }
    s
}

/// How far from 1 a TUM quaternion's norm may be. Looser than [`Pose`]'s `FromStr` (1e-3):
/// files written by other tools (evo, ORB-SLAM) round the components to 6-7 digits.
pub const TUM_QUAT_NORM_TOLERANCE: f32 = 1e-2;

/// The names of a TUM line's eight values, for messages.
const TUM_FIELDS: [&str; 8] = ["t", "tx", "ty", "tz", "qx", "qy", "qz", "qw"];

/// Why one TUM line (already trimmed, not blank or a comment) is not a pose after `previous_t`.
fn parse_tum_line(line: &str, previous_t: Option<f64>) -> Result<StampedPose, String> {
    let parts: Vec<&str> = line.split_whitespace().collect();
    if parts.len() != TUM_FIELDS.len() {
        return Err(format!(
            "expected 8 numbers \"t tx ty tz qx qy qz qw\", got {} in {line:?}",
            parts.len()
        ));
    }
    // The time is kept as f64; the pose values are read straight into f32 (not through f64)
    // so that what `to_tum` wrote reads back bit for bit.
    let mut t_s = 0f64;
    let mut v = [0f32; 7];
    for (k, (text, name)) in parts.iter().zip(TUM_FIELDS).enumerate() {
        let wide: f64 = text
            .parse()
            .map_err(|_| format!("{name} = {text:?} is not a number (in {line:?})"))?;
        if !wide.is_finite() {
            return Err(format!(
                "{name} = {text} is not finite: every value must be a finite number"
            ));
        }
        if k == 0 {
            t_s = wide;
            continue;
        }
        let narrow: f32 = text.parse().unwrap_or(f32::INFINITY);
        if !narrow.is_finite() {
            return Err(format!(
                "{name} = {text} is out of range: allowed magnitudes up to {:e}",
                f32::MAX
            ));
        }
        v[k - 1] = narrow;
    }
    if let Some(previous) = previous_t
        && t_s <= previous
    {
        return Err(format!(
            "t = {} s does not come after the previous pose's {previous} s (time stamps must \
             increase strictly: a repeated stamp would make matching poses ambiguous)",
            parts[0]
        ));
    }
    let q = Quat::from_xyzw(v[3], v[4], v[5], v[6]);
    let norm = q.length();
    if (norm - 1.0).abs() > TUM_QUAT_NORM_TOLERANCE {
        return Err(format!(
            "quaternion (qx qy qz qw) has norm {norm}: allowed a unit quaternion, norm within \
             {TUM_QUAT_NORM_TOLERANCE} of 1"
        ));
    }
    Ok(StampedPose {
        t_s,
        pose: Pose::new(q, Vec3::new(v[0], v[1], v[2])),
    })
}

/// Parses TUM text; blank lines and `#` comments are skipped. Every value must be finite,
/// every quaternion unit (within [`TUM_QUAT_NORM_TOLERANCE`]) and the time stamps must increase
/// strictly, so that matching two trajectories by stamp has one answer. `path` is only used in
/// errors.
pub fn parse_tum(text: &str, path: &str) -> Result<Vec<StampedPose>, PoseError> {
    let mut out: Vec<StampedPose> = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let pose = parse_tum_line(line, out.last().map(|p| p.t_s)).map_err(|reason| {
            PoseError::TumLine {
                line: i + 1,
                reason,
                path: path.to_owned(),
            }
        })?;
        out.push(pose);
    }
    Ok(out)
}

/// Reads a TUM file.
pub fn read_tum(path: &Path) -> Result<Vec<StampedPose>, PoseError> {
    let text = std::fs::read_to_string(path).map_err(|source| PoseError::Io {
        source,
        path: path.display().to_string(),
    })?;
    parse_tum(&text, &path.display().to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tum_round_trip_is_exact() {
        let traj = vec![
            StampedPose {
                t_s: 0.0,
                pose: Pose::new(Quat::from_rotation_y(0.3), Vec3::new(1.5, -2.25, 3.0)),
            },
            StampedPose {
                t_s: 1.0 / 15.0,
                pose: Pose::new(Quat::from_rotation_x(-1.1), Vec3::new(0.1, 0.2, 0.3)),
            },
        ];
        let back = parse_tum(&to_tum(&traj), "mem").expect("parses");
        assert_eq!(back.len(), 2);
        for (a, b) in traj.iter().zip(&back) {
            assert_eq!(a.pose, b.pose);
            assert!((a.t_s - b.t_s).abs() < 1e-6);
        }
    }

    #[test]
    fn looking_and_inverse_agree() {
        let pose = Pose::looking(Vec3::new(1.0, 2.0, 3.0), Vec3::new(0.0, 0.1, -1.0), Vec3::Y)
            .expect("non-degenerate");
        assert!((pose.forward() - Vec3::new(0.0, 0.1, -1.0).normalize()).length() < 1e-6);
        let p = Vec3::new(0.5, -0.25, 4.0);
        let back = pose.inverse().transform_point(pose.transform_point(p));
        assert!((back - p).length() < 1e-5);
    }

    /// The message of the one error `text` gives.
    fn tum_error(text: &str) -> String {
        parse_tum(text, "x.tum")
            .expect_err("the text is rejected")
            .to_string()
    }

    #[test]
    fn repeated_or_decreasing_tum_stamps_are_rejected_with_the_line() {
        let e = tum_error("0 0 0 0 0 0 0 1\n# c\n\n0 1 2 3 0 0 0 1\n");
        assert!(e.starts_with("line 4: t = 0 s does not come after"), "{e}");
        assert!(e.ends_with(": x.tum"), "{e}");
        let e = tum_error("1 0 0 0 0 0 0 1\n0.5 0 0 0 0 0 0 1\n");
        assert!(
            e.contains("line 2: t = 0.5 s") && e.contains("increase strictly"),
            "{e}"
        );
        assert!(parse_tum("0 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 0 1\n", "x").is_ok());
    }

    #[test]
    fn a_bad_tum_value_is_named_with_why() {
        let e = tum_error("0 0 0 0 0 0 0 2\n");
        assert!(
            e.contains("line 1: quaternion (qx qy qz qw) has norm 2"),
            "{e}"
        );
        assert!(e.contains("within 0.01 of 1"), "{e}");
        let e = tum_error("0 nan 0 0 0 0 0 1\n");
        assert!(e.contains("tx = nan is not finite"), "{e}");
        let e = tum_error("inf 0 0 0 0 0 0 1\n");
        assert!(e.contains("t = inf is not finite"), "{e}");
        let e = tum_error("0 0 1e39 0 0 0 0 1\n");
        assert!(e.contains("ty = 1e39 is out of range"), "{e}");
        let e = tum_error("0 0 0 x 0 0 0 1\n");
        assert!(e.contains("tz = \"x\" is not a number"), "{e}");
        let e = tum_error("0 0 0 0 0 0 1\n");
        assert!(e.contains("expected 8 numbers"), "{e}");
    }

    #[test]
    fn bad_pose_text_is_rejected() {
        assert!("1 2 3".parse::<Pose>().is_err());
        assert!("0 0 0 0 0 0 2".parse::<Pose>().is_err());
        assert!("0 0 0 0 0 0 1".parse::<Pose>().is_ok());
        assert!("0 0 0 0 0 0 NaN".parse::<Pose>().is_err());
    }
}
