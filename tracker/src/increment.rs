//! The 6-DoF pose increment that Powell optimises, applied to the previous estimate.
//!
//! An increment is a 6-vector `[tx, ty, tz, rx, ry, rz]`:
//! - `tx, ty, tz`: a translation in millimetres along the *previous camera's* axes (OpenCV:
//!   x right, y down, z forward);
//! - `rx, ry, rz`: a rotation vector about the previous camera's axes through its centre,
//!   in *lever units*: the rotation is `(rx, ry, rz) / lever_mm` radians. Turning by one lever
//!   unit moves a point `lever_mm` ahead of the camera (or beside the axis, for roll) by about
//!   1 mm, so one unit of any coordinate moves the scene about as much as 1 mm of translation
//!   does and Powell's isotropic tolerances and unit start directions suit all six. The default
//!   lever, [`DEFAULT_LEVER_MM`] = 10 mm, is a typical distance from the bronchoscope tip to the
//!   airway wall it sees (the optics' best range is 10–40 mm, REFERENCE.md).
//!
//! The candidate pose is `world_from_candidate = world_from_previous ∘ previous_from_candidate`,
//! with `previous_from_candidate = (exp(r / lever_mm), t)`: the exponential of the product group
//! SO(3) × R³ rather than SE(3)'s screw exponential. Translation and rotation then stay
//! decoupled: `tx` is exactly a 1 mm step to the camera's right whatever the rotation part, so
//! each Powell coordinate is one physical motion of the scope. The zero increment is the
//! previous pose; [`PoseIncrement::increment_to`] is the inverse map (for rotations below π).
//!
//! Arithmetic is `f64`; [`Pose`] (f32) is converted only at the boundary.

use bronchosim::pose::Pose;
use glam::{DQuat, DVec3};

/// A 6-DoF increment `[tx, ty, tz (mm), rx, ry, rz (lever units)]`, see the module docs.
pub type Increment = [f64; 6];

/// Default lever length, mm: one rotation unit is `1 / 10` rad, which moves a wall point 10 mm
/// ahead by about 1 mm.
pub const DEFAULT_LEVER_MM: f64 = 10.0;

/// Below this rotation angle (rad) the exponential and logarithm use their Taylor forms.
const SMALL_ANGLE_RAD: f64 = 1e-8;

/// A rigid transform in `f64`, for exact-enough arithmetic inside the optimiser.
///
/// Like [`Pose`], `p_to = rotation * p_from + translation_mm`; name values `to_from_from`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseF64 {
    /// Rotation (unit quaternion).
    pub rotation: DQuat,
    /// Translation, mm.
    pub translation_mm: DVec3,
}

impl PoseF64 {
    /// The identity transform.
    pub const IDENTITY: PoseF64 = PoseF64 {
        rotation: DQuat::IDENTITY,
        translation_mm: DVec3::ZERO,
    };

    /// Widens an `f32` pose.
    pub fn from_pose(pose: &Pose) -> Self {
        Self {
            rotation: pose.rotation.as_dquat(),
            translation_mm: pose.translation_mm.as_dvec3(),
        }
    }

    /// Narrows to an `f32` pose (the rotation is renormalised in `f32`).
    pub fn to_pose(&self) -> Pose {
        Pose::new(self.rotation.as_quat(), self.translation_mm.as_vec3())
    }

    /// Composition `self ∘ other` (apply `other` first).
    pub fn compose(&self, other: &PoseF64) -> PoseF64 {
        PoseF64 {
            rotation: (self.rotation * other.rotation).normalize(),
            translation_mm: self.rotation * other.translation_mm + self.translation_mm,
        }
    }

    /// The inverse transform.
    pub fn inverse(&self) -> PoseF64 {
        let inverse = self.rotation.conjugate();
        PoseF64 {
            rotation: inverse,
            translation_mm: -(inverse * self.translation_mm),
        }
    }

    /// Whether every component is finite (a NaN pose cannot seed an increment).
    pub fn is_finite(&self) -> bool {
        self.rotation.is_finite() && self.translation_mm.is_finite()
    }
}

/// Why an increment chart could not be made.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum IncrementError {
    /// The lever length is not a positive finite number of millimetres.
    #[error(
        "increment lever_mm = {lever_mm} is not allowed; it must be finite and > 0 (default {DEFAULT_LEVER_MM} mm)"
    )]
    Lever {
        /// The value given.
        lever_mm: f64,
    },
    /// The previous pose has a NaN or infinite component, or a zero quaternion.
    #[error("increment base pose is not finite or its rotation is not a unit quaternion")]
    BaseNotFinite,
}

/// `previous_from_candidate = (exp(r / lever_mm), t)` for an increment (the chart's exponential).
pub fn previous_from_candidate(increment: &Increment, lever_mm: f64) -> PoseF64 {
    let rotation_rad = DVec3::new(increment[3], increment[4], increment[5]) / lever_mm;
    PoseF64 {
        rotation: exp_rotation(rotation_rad),
        translation_mm: DVec3::new(increment[0], increment[1], increment[2]),
    }
}

/// The increment whose [`previous_from_candidate`] is `transform` (the chart's logarithm; the
/// rotation part is the one of angle at most π).
pub fn increment_of(transform: &PoseF64, lever_mm: f64) -> Increment {
    let r = log_rotation(transform.rotation) * lever_mm;
    let t = transform.translation_mm;
    [t.x, t.y, t.z, r.x, r.y, r.z]
}

/// Unit quaternion of a rotation vector (radians), accurate for tiny angles.
fn exp_rotation(rotation_rad: DVec3) -> DQuat {
    let angle = rotation_rad.length();
    // q = (sin(θ/2) · axis, cos(θ/2)); sin(θ/2)/θ → 1/2 as θ → 0.
    let (half_sin_over_angle, half_cos) = if angle < SMALL_ANGLE_RAD {
        (0.5, 1.0)
    } else {
        let half = 0.5 * angle;
        (half.sin() / angle, half.cos())
    };
    let v = rotation_rad * half_sin_over_angle;
    DQuat::from_xyzw(v.x, v.y, v.z, half_cos).normalize()
}

/// Rotation vector (radians, angle in [0, π]) of a unit quaternion.
fn log_rotation(rotation: DQuat) -> DVec3 {
    // q and −q are the same rotation; take the one with w ≥ 0 so the angle is at most π.
    let q = if rotation.w < 0.0 {
        -rotation
    } else {
        rotation
    };
    let v = DVec3::new(q.x, q.y, q.z);
    let s = v.length();
    if s < SMALL_ANGLE_RAD {
        // angle = 2 atan2(s, w) ≈ 2 s / w for tiny s.
        v * (2.0 / q.w)
    } else {
        v * (2.0 * s.atan2(q.w) / s)
    }
}

/// Increments around one previous estimate: maps Powell's 6-vectors to candidate poses.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseIncrement {
    world_from_previous: PoseF64,
    lever_mm: f64,
}

impl PoseIncrement {
    /// Increments around `previous` (`world_from_camera`), rotation units of `1 / lever_mm` rad.
    pub fn new(previous: &Pose, lever_mm: f64) -> Result<Self, IncrementError> {
        Self::from_f64(PoseF64::from_pose(previous), lever_mm)
    }

    /// As [`PoseIncrement::new`] for an `f64` pose (renormalised).
    pub fn from_f64(previous: PoseF64, lever_mm: f64) -> Result<Self, IncrementError> {
        if !(lever_mm.is_finite() && lever_mm > 0.0) {
            return Err(IncrementError::Lever { lever_mm });
        }
        let norm = previous.rotation.length();
        if !previous.is_finite() || norm < 1e-6 {
            return Err(IncrementError::BaseNotFinite);
        }
        Ok(Self {
            world_from_previous: PoseF64 {
                rotation: previous.rotation / norm,
                translation_mm: previous.translation_mm,
            },
            lever_mm,
        })
    }

    /// The lever length, mm.
    pub fn lever_mm(&self) -> f64 {
        self.lever_mm
    }

    /// The pose the increments are taken around (`world_from_previous`).
    pub fn previous(&self) -> PoseF64 {
        self.world_from_previous
    }

    /// The candidate pose `world_from_candidate` for an increment, in `f64`.
    pub fn candidate_f64(&self, increment: &Increment) -> PoseF64 {
        self.world_from_previous
            .compose(&previous_from_candidate(increment, self.lever_mm))
    }

    /// The candidate pose for an increment, as the `f32` [`Pose`] the renderer takes.
    pub fn candidate(&self, increment: &Increment) -> Pose {
        self.candidate_f64(increment).to_pose()
    }

    /// The increment that reaches `target` (`world_from_camera`): the inverse of
    /// [`PoseIncrement::candidate`] for rotations below π.
    pub fn increment_to(&self, target: &Pose) -> Increment {
        self.increment_to_f64(&PoseF64::from_pose(target))
    }

    /// As [`PoseIncrement::increment_to`] for an `f64` pose.
    pub fn increment_to_f64(&self, world_from_target: &PoseF64) -> Increment {
        let previous_from_target = self
            .world_from_previous
            .inverse()
            .compose(world_from_target);
        increment_of(&previous_from_target, self.lever_mm)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{Quat, Vec3};

    fn previous() -> Pose {
        Pose::looking(
            Vec3::new(3.0, -20.0, 45.0),
            Vec3::new(0.1, 0.15, -1.0),
            Vec3::new(0.0, 1.0, 0.0),
        )
        .expect("non-degenerate")
    }

    fn chart() -> PoseIncrement {
        PoseIncrement::new(&previous(), DEFAULT_LEVER_MM).expect("valid base")
    }

    fn close(a: DVec3, b: DVec3, tol: f64) -> bool {
        (a - b).length() <= tol
    }

    fn rotation_gap_rad(a: DQuat, b: DQuat) -> f64 {
        log_rotation(a.conjugate() * b).length()
    }

    #[test]
    fn zero_increment_is_the_previous_pose() {
        let c = chart();
        let same = c.candidate_f64(&[0.0; 6]);
        assert_eq!(same.translation_mm, c.previous().translation_mm);
        assert!(rotation_gap_rad(same.rotation, c.previous().rotation) < 1e-15);
        let as_f32 = c.candidate(&[0.0; 6]);
        assert_eq!(as_f32.translation_mm, previous().translation_mm);
        assert!(as_f32.angle_to(&previous()) < 1e-6);
        assert_eq!(previous_from_candidate(&[0.0; 6], 7.0), PoseF64::IDENTITY);
    }

    #[test]
    fn translation_moves_along_the_previous_camera_axes() {
        let c = chart();
        let base = c.previous();
        for axis in 0..3 {
            let mut inc = [0.0; 6];
            inc[axis] = 2.5;
            let moved = c.candidate_f64(&inc);
            let mut unit = DVec3::ZERO;
            unit[axis] = 1.0;
            let expected = base.translation_mm + base.rotation * unit * 2.5;
            assert!(close(moved.translation_mm, expected, 1e-12), "axis {axis}");
            assert!(rotation_gap_rad(moved.rotation, base.rotation) < 1e-15);
        }
    }

    #[test]
    fn one_rotation_unit_moves_a_point_a_lever_ahead_by_about_a_millimetre() {
        let c = chart();
        let base = c.previous();
        let ahead_world =
            base.rotation * DVec3::new(0.0, 0.0, DEFAULT_LEVER_MM) + base.translation_mm;
        for (axis, expected_move_mm) in [(3, 1.0), (4, 1.0), (5, 0.0)] {
            let mut inc = [0.0; 6];
            inc[axis] = 1.0;
            let moved = c.candidate_f64(&inc);
            // Where the point on the old optical axis appears after the turn, in world terms:
            // the point the new camera has at the same camera coordinates.
            let new_ahead =
                moved.rotation * DVec3::new(0.0, 0.0, DEFAULT_LEVER_MM) + moved.translation_mm;
            let moved_mm = (new_ahead - ahead_world).length();
            // Chord of a 0.1 rad turn at 10 mm: 2 · 10 · sin(0.05) = 0.99958 mm.
            assert!(
                (moved_mm - expected_move_mm).abs() < 1e-3,
                "axis {axis}: {moved_mm}"
            );
            assert!(close(moved.translation_mm, base.translation_mm, 1e-12));
        }
        // Roll (rz) moves a point beside the axis instead.
        let rolled = c.candidate_f64(&[0.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
        let side = DVec3::new(DEFAULT_LEVER_MM, 0.0, 0.0);
        let moved_mm = ((rolled.rotation * side) - (base.rotation * side)).length();
        assert!((moved_mm - 1.0).abs() < 1e-3, "roll: {moved_mm}");
    }

    #[test]
    fn roll_by_a_quarter_turn_maps_camera_axes() {
        let c = chart();
        let base = c.previous();
        let quarter = DEFAULT_LEVER_MM * std::f64::consts::FRAC_PI_2;
        let rolled = c.candidate_f64(&[0.0, 0.0, 0.0, 0.0, 0.0, quarter]);
        // Rotating the camera +90° about its z axis: its new x axis is the old y axis.
        assert!(close(
            rolled.rotation * DVec3::X,
            base.rotation * DVec3::Y,
            1e-12
        ));
        assert!(close(
            rolled.rotation * DVec3::Z,
            base.rotation * DVec3::Z,
            1e-12
        ));
    }

    #[test]
    fn small_increments_compose_additively_to_first_order() {
        let a: Increment = [0.3, -0.2, 0.5, 0.04, -0.03, 0.02];
        let b: Increment = [-0.1, 0.25, 0.2, -0.02, 0.05, 0.03];
        for scale in [1.0, 0.1, 0.01] {
            let sa = a.map(|v| v * scale);
            let sb = b.map(|v| v * scale);
            let step_a = chart().candidate_f64(&sa);
            let then_b = PoseIncrement::from_f64(step_a, DEFAULT_LEVER_MM)
                .expect("valid base")
                .candidate_f64(&sb);
            let mut sum = [0.0; 6];
            for i in 0..6 {
                sum[i] = sa[i] + sb[i];
            }
            let at_once = chart().candidate_f64(&sum);
            // The difference is second order: a rotation by one step turns the other's
            // translation, and rotations commute only to first order.
            let second_order = scale * scale;
            let gap_mm = (then_b.translation_mm - at_once.translation_mm).length();
            let gap_rad = rotation_gap_rad(then_b.rotation, at_once.rotation);
            assert!(gap_mm < 0.01 * second_order, "scale {scale}: {gap_mm} mm");
            assert!(
                gap_rad < 1e-4 * second_order,
                "scale {scale}: {gap_rad} rad"
            );
        }
    }

    #[test]
    fn pure_translations_and_coaxial_rotations_compose_exactly() {
        let t1: Increment = [1.0, 2.0, -0.5, 0.0, 0.0, 0.0];
        let t2: Increment = [-0.25, 0.5, 3.0, 0.0, 0.0, 0.0];
        let after = PoseIncrement::from_f64(chart().candidate_f64(&t1), DEFAULT_LEVER_MM)
            .expect("valid")
            .candidate_f64(&t2);
        let once = chart().candidate_f64(&[0.75, 2.5, 2.5, 0.0, 0.0, 0.0]);
        assert!(close(after.translation_mm, once.translation_mm, 1e-12));

        let axis = DVec3::new(1.0, -2.0, 0.5).normalize();
        let r1 = axis * 0.7;
        let r2 = axis * -1.9;
        let inc = |r: DVec3| [0.0, 0.0, 0.0, r.x, r.y, r.z];
        let after = PoseIncrement::from_f64(chart().candidate_f64(&inc(r1)), DEFAULT_LEVER_MM)
            .expect("valid")
            .candidate_f64(&inc(r2));
        let once = chart().candidate_f64(&inc(r1 + r2));
        assert!(rotation_gap_rad(after.rotation, once.rotation) < 1e-12);
    }

    #[test]
    fn increment_to_inverts_candidate() {
        let c = chart();
        for inc in [
            [0.0; 6],
            [1.0, -2.0, 3.0, 0.5, -0.25, 0.125],
            [0.0, 0.0, 0.0, 1e-12, -3e-12, 2e-12],
            [-4.0, 0.5, 12.0, 20.0, -10.0, 15.0], // a 2.7 rad turn
        ] {
            let back = c.increment_to_f64(&c.candidate_f64(&inc));
            for i in 0..6 {
                assert!((back[i] - inc[i]).abs() < 1e-9, "{inc:?} -> {back:?}");
            }
        }
        // Through the f32 boundary: a pose 2 mm and 3° away.
        let target = Pose::new(
            previous().rotation * Quat::from_rotation_x(3f32.to_radians()),
            previous().transform_point(Vec3::new(0.0, 0.0, 2.0)),
        );
        let inc = c.increment_to(&target);
        assert!((inc[2] - 2.0).abs() < 1e-4, "{inc:?}");
        assert!(
            (inc[3] - DEFAULT_LEVER_MM * 3f64.to_radians()).abs() < 1e-4,
            "{inc:?}"
        );
        let there = c.candidate(&inc);
        assert!((there.translation_mm - target.translation_mm).length() < 1e-4);
        assert!(there.angle_to(&target) < 1e-3);
    }

    #[test]
    fn bad_lever_or_base_is_an_error() {
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(matches!(
                PoseIncrement::new(&previous(), bad),
                Err(IncrementError::Lever { .. })
            ));
        }
        let nan_pose = Pose {
            rotation: Quat::IDENTITY,
            translation_mm: Vec3::new(f32::NAN, 0.0, 0.0),
        };
        assert_eq!(
            PoseIncrement::new(&nan_pose, 10.0),
            Err(IncrementError::BaseNotFinite)
        );
        let zero_rotation = Pose {
            rotation: Quat::from_xyzw(0.0, 0.0, 0.0, 0.0),
            translation_mm: Vec3::ZERO,
        };
        assert_eq!(
            PoseIncrement::new(&zero_rotation, 10.0),
            Err(IncrementError::BaseNotFinite)
        );
        let message = IncrementError::Lever { lever_mm: -1.0 }.to_string();
        assert!(
            message.contains("lever_mm") && message.contains("> 0"),
            "{message}"
        );
    }
}

#[cfg(test)]
mod powell_tests {
    use super::*;
    use crate::powell::{PowellOptions, minimize};
    use glam::{Quat, Vec3};

    /// Powell in increment coordinates recovers a pose 3 mm and 6° from the start, for a cost
    /// that is the squared misplacement of wall points seen by the candidate camera (a stand-in
    /// for the rendered-view costs of the tracker).
    #[test]
    fn powell_recovers_a_pose_offset_through_the_chart() {
        let truth = PoseF64::from_pose(&Pose::new(
            Quat::from_euler(glam::EulerRot::XYZ, 0.2, -0.4, 0.1),
            Vec3::new(2.0, -1.0, 5.0),
        ));
        let chart = PoseIncrement::from_f64(
            truth.compose(&previous_from_candidate(
                &[1.5, -2.0, 1.5, 0.6, -0.5, 0.7],
                DEFAULT_LEVER_MM,
            )),
            DEFAULT_LEVER_MM,
        )
        .expect("valid base");
        let wall_world = [
            DVec3::new(8.0, 0.0, 20.0),
            DVec3::new(-4.0, 6.0, 18.0),
            DVec3::new(0.0, -5.0, 25.0),
            DVec3::new(3.0, 3.0, 12.0),
        ];
        let truth_from_world = truth.inverse();
        let mut counts = Vec::new();
        for reevaluate_line_start in [true, false] {
            let options = PowellOptions {
                reevaluate_line_start,
                ..PowellOptions::default()
            };
            let r = minimize(
                |x: &[f64; 6]| {
                    let candidate_from_world = chart.candidate_f64(x).inverse();
                    wall_world
                        .iter()
                        .map(|p| {
                            let seen = candidate_from_world.compose(&PoseF64 {
                                rotation: DQuat::IDENTITY,
                                translation_mm: *p,
                            });
                            let wanted =
                                truth_from_world.rotation * *p + truth_from_world.translation_mm;
                            (seen.translation_mm - wanted).length_squared()
                        })
                        .sum::<f64>()
                },
                [0.0; 6],
                &options,
            )
            .expect("valid start");
            let found = chart.candidate_f64(&r.x);
            let gap_mm = (found.translation_mm - truth.translation_mm).length();
            let gap_rad = log_rotation(found.rotation.conjugate() * truth.rotation).length();
            assert!(r.converged, "{:?}", r.status);
            assert!(
                gap_mm < 1e-3 && gap_rad < 1e-4,
                "{gap_mm} mm, {gap_rad} rad"
            );
            counts.push((r.x, r.nfev, r.line_searches));
        }
        // Observed: 848 evaluations with scipy's counting, 758 reusing each line's start value
        // (90 line searches, 14 sweeps); the same path either way.
        assert_eq!(counts[0].0, counts[1].0);
        assert_eq!(counts[0].1, counts[1].1 + counts[1].2);
    }
}
