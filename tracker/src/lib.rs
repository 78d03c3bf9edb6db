//! # bronchosim-tracker — PANSv2 bronchoscope localisation
//!
//! Estimates the 6-DoF pose of a bronchoscope in the CT (world) frame from per-frame cues
//! (relative depth, landmark detections) and the airway alone, by minimising the PANSv2 cost
//! (depth NCC + landmark alignment + centerline constraint) with Powell's method, and
//! re-initialising automatically after failures. It never sees the true pose after the first
//! frame, so it runs unchanged on a real patient's airway and real frames.
//!
//! The parts:
//! - [`tracker`]: [`Tracker`], one [`Tracker::track`] call per frame: Powell from the previous
//!   estimate, failure test against `tau`, automatic re-initialisation at the voted branch;
//! - [`map`]: [`TrackerMap`], everything the tracker knows of an airway (render scene,
//!   landmarks, centerlines, names), built once from a loaded [`bronchosim::airway::Airway`];
//! - [`cost`]: the PANSv2 cost (depth NCC, landmark alignment, centerline prior) and its
//!   allocation-free evaluation;
//! - [`voting`]: the branch-level location from landmark detections, voted over a window;
//! - [`params`]: [`TrackerParams`], the `[tracker]` section of a scenario;
//! - [`cues`]: what the tracker is told about each frame;
//! - [`powell`]: Powell's method with Brent line searches, as scipy's
//!   `minimize(method="Powell")`;
//! - [`increment`]: the 6-vector pose increment Powell optimises, applied to the previous
//!   estimate in its camera frame;
//! - [`metrics`]: per-frame position and orientation errors, ATE, SR-5/SR-10, filtered metrics,
//!   re-initialisation events and recovery times.
//!
//! Powell searching pose increments around a previous estimate, here for a cost that compares
//! where a candidate camera sees three wall points with where the true camera sees them:
//!
//! ```
//! use bronchosim::pose::Pose;
//! use bronchosim_tracker::increment::{DEFAULT_LEVER_MM, PoseIncrement};
//! use bronchosim_tracker::metrics::pose_error;
//! use bronchosim_tracker::powell::{PowellOptions, minimize};
//! use glam::{Quat, Vec3};
//!
//! let truth = Pose::new(Quat::from_rotation_y(0.3), Vec3::new(2.0, -1.0, 5.0));
//! let previous = Pose::new(Quat::from_rotation_y(0.25), Vec3::new(1.0, -0.5, 4.0));
//! let chart = PoseIncrement::new(&previous, DEFAULT_LEVER_MM)?;
//! let wall_world = [Vec3::new(8.0, 0.0, 20.0), Vec3::new(-4.0, 6.0, 18.0), Vec3::new(0.0, -5.0, 25.0)];
//! let cost = |x: &[f64; 6]| {
//!     let candidate = chart.candidate(x);
//!     wall_world
//!         .iter()
//!         .map(|&p| {
//!             let seen = candidate.inverse().transform_point(p);
//!             let wanted = truth.inverse().transform_point(p);
//!             f64::from((seen - wanted).length_squared())
//!         })
//!         .sum::<f64>()
//! };
//! let result = minimize(cost, [0.0; 6], &PowellOptions::default())?;
//! let (error_mm, angle_deg) = pose_error(&truth, &chart.candidate(&result.x));
//! assert!(error_mm < 0.01 && angle_deg < 0.01, "{error_mm} mm, {angle_deg} deg");
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod cost;
pub mod cues;
pub mod increment;
pub mod map;
pub mod metrics;
pub mod params;
pub mod powell;
#[cfg(test)]
mod testkit;
pub mod tracker;
pub mod voting;

pub use cost::CostTerms;
pub use map::TrackerMap;
pub use params::{TrackerParamError, TrackerParams};
pub use tracker::{FrameEstimate, Tracker, TrackerError};
