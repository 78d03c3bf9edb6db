//! Visual artifacts of bronchoscopy video, the EAD classes.
//!
//! Each artifact is driven by an event from a scenario's `[[artifacts]]` list: a kind, when it
//! happens (a scripted start and duration, or a random rate), how strong it is, and optionally
//! where in the image. This module holds that description as plain serde data
//! ([`ArtifactEvent`]) with its range checks, and fixes each kind's bit in a frame's artifact
//! mask ([`ArtifactKind::mask_bit`]); the code that draws the artifacts is separate and reads
//! these types.

mod spec;

pub use spec::{ArtifactEvent, ArtifactKind, ArtifactSpecError, Occurrence};
