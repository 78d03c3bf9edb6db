//! # bronchosim-tracker — PANSv2 bronchoscope localisation
//!
//! Estimates the 6-DoF pose of a bronchoscope in the CT (world) frame from per-frame cues
//! (relative depth, landmark detections) and the airway alone, by minimising the PANSv2 cost
//! (depth NCC + landmark alignment + centerline constraint) with Powell's method, and
//! re-initialising automatically after failures. It never sees the true pose after the first
//! frame, so it runs unchanged on a real patient's airway and real frames.
//!
//! This far the crate holds the optimisation and evaluation foundations:
//! - [`powell`]: Powell's method with Brent line searches, as scipy's
//!   `minimize(method="Powell")`;
//! - [`increment`]: the 6-vector pose increment Powell optimises, applied to the previous
//!   estimate in its camera frame;
//! - [`metrics`]: per-frame position and orientation errors, ATE, SR-5/SR-10, filtered metrics,
//!   re-initialisation events and recovery times.

pub mod increment;
pub mod metrics;
pub mod powell;
