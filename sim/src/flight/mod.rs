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
//! How [`plan`] makes a flight:
//! - **Legs.** A leg is a chain of branches from the first route branch (the trachea for a
//!   survey) down to a target; its arc length `s` is the raw centerline arc length, summed over
//!   the branches. Each branch's curve enters smoothly from its parent (a Hermite curve leaving
//!   in the parent's direction and joining the daughter's centerline about three radii in), so a
//!   leg has no corners at carinas, and legs that share branches share those curves bit for bit.
//! - **Timeline.** A state machine steps at [`TIMELINE_HZ`] through advances (insertion at
//!   `insertion_speed_mm_per_s` with a smooth seeded variation, accelerating from rest and
//!   slowing before each target), retreats (withdrawals) and holds: pauses, look-arounds at each
//!   carina passed (the scope stops a few radii short of it), wall events, and a
//!   [`SWITCH_DWELL_S`] dwell at the carina where the scope changes from one leg to another
//!   (after a withdrawal, between survey targets) while the view turns to the new branch.
//!   Scripted events start at their `start_s`; a pause or wall event that falls inside another
//!   hold starts when that hold ends. A route ends a little short of the last branch's distal
//!   end; a survey visits each lobe's segmental (or lobar) bronchi in Boyden order, withdrawing
//!   to the carina shared with the next target, and ends back at the main carina.
//! - **Pose.** The camera sits on the curve plus a smooth seeded lateral offset (at most
//!   `centerline_offset_fraction` × the radius) plus tremor (three sines per axis around
//!   `tremor_frequency_hz`, at most `tremor_amplitude_mm`). Both are bounded so that the lens
//!   stays at least [`WALL_MARGIN_MM`] from the wall outside wall events: each curve vertex knows
//!   its wall distance, and a point closer to the curve than that distance is inside the lumen.
//!   The optical axis aims at the curve point `look_ahead_mm` ahead, bent at most
//!   `tip_bend_max_deg` from the shaft (the direction from the curve 6 mm behind the tip), in
//!   the one plane that holds the shaft and the target; the image is then rolled by `roll_deg`
//!   plus a slow seeded wander (the roll reference is a twist-free frame carried down the tree
//!   from the trachea, where roll 0 puts the patient's back at the image bottom). A look-around
//!   swings the view by `look_around_deg` each way in the camera's vertical plane and back.
//!   The roll does not follow the bend (a real scope rolls to put its single bending plane on
//!   the target; here the bend plane is free).
//! - **Wall events.** The tip leaves the path towards the wall on the side `side_deg` of the
//!   image (measured on the mesh when the event starts), reaches it at 35 % of `duration_s`,
//!   stays until 65 % and returns; an approach stops `distance_mm` from the wall, a contact
//!   touches it (lens on the wall, tilted 45° towards it) and only then is
//!   [`FlightSample::wall_contact`] true. The scope does not advance during a wall event.
//! - **Breathing** moves the anatomy along its own centerline relative to the scope (the scope
//!   is held by the airway, so the relative motion is mostly axial): the camera's place on the
//!   static CT airway is `s − amplitude_mm·sin(2π·rate_per_min/60·t)`, and
//!   [`FlightSample::breathing_offset_mm`] is the resulting displacement of the anatomy at the
//!   tip. Keeping the motion on the curve keeps the camera inside the lumen.
//! - **Seeds.** Every random draw comes from `seed::stream(seed, "flight.<what>", i)` (speed,
//!   offset, roll, tremor, wall); the same seed gives bit-identical samples.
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
