//! Scripted bronchoscope flights.
//!
//! A flight says how the scope moves through an airway: which branches it follows (a `route` of
//! Boyden names, or a `survey` of every lobe), how fast, and what the hand adds on the way
//! (pauses, roll, tip bending, tremor, looking around at carinas, withdrawals, wall approaches and
//! contacts) plus the patient's breathing. This module holds that description as plain serde data
//! ([`FlightSpec`], the `[flight]` section of a scenario file) with its documented defaults and
//! range checks ([`FlightSpec::validate`]); the planner that turns it into poses is separate and
//! reads these types.
//!
//! Units are in the field names (`_s`, `_mm`, `_mm_per_s`, `_hz`, `_per_min`); angles are
//! degrees here because people write these values in files.

mod spec;

pub use spec::{
    Breathing, FlightKind, FlightSpec, FlightSpecError, Pause, SurveyDepth, WallEvent,
    WallEventKind, Withdrawal, defaults, is_branch_name,
};
