//! Scripted bronchoscope flights.
//!
//! A flight says how the scope moves through an airway: which branches it follows (a `route` of
//! Boyden names, or a `survey` of every lobe), how fast, and what the hand adds on the way
//! (pauses, roll, tip bending, tremor, looking around at carinas, withdrawals, wall approaches and
//! contacts) plus the patient's breathing. [`FlightSpec`] holds that description as plain serde
//! data (the `[flight]` section of a scenario file) with its documented defaults and range checks
//! ([`FlightSpec::validate`]); [`plan`] turns it and an airway into a [`Flight`], a continuous
//! trajectory sampled with [`Flight::sample`].
//!
//! Units are in the field names (`_s`, `_mm`, `_mm_per_s`, `_hz`, `_per_min`); angles are
//! degrees in the spec because people write these values in files, radians in code.

mod curve;
mod plan;
mod spec;
#[cfg(test)]
mod tests;

pub use plan::{
    Flight, FlightError, FlightSample, SWITCH_DWELL_S, TIMELINE_HZ, WALL_MARGIN_MM, plan,
};
pub use spec::{
    Breathing, FlightKind, FlightSpec, FlightSpecError, Pause, SurveyDepth, WallEvent,
    WallEventKind, Withdrawal, defaults, is_branch_name,
};
