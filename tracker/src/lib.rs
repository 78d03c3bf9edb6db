//! # bronchosim-tracker — PANSv2 bronchoscope localisation
//!
//! Estimates the 6-DoF pose of a bronchoscope in the CT (world) frame from per-frame cues
//! (relative depth, landmark detections) and the airway alone, by minimising the PANSv2 cost
//! (depth NCC + landmark alignment + centerline constraint) with Powell's method, and
//! re-initialising automatically after failures. It never sees the true pose after the first
//! frame, so it runs unchanged on a real patient's airway and real frames.
