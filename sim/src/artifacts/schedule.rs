//! The resolved artifact timeline: scripted events plus random occurrences drawn from the seed.

use rand::Rng;

use super::spec::{ArtifactEvent, ArtifactKind, ArtifactSpecError, Occurrence};
use crate::seed;

/// The longest flight a schedule accepts, seconds (a day: far beyond any procedure, and it keeps
/// the number of random occurrences bounded).
pub const MAX_FLIGHT_S: f64 = 86_400.0;

/// Why a schedule could not be made.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ArtifactError {
    /// One `[[artifacts]]` event is invalid.
    #[error("artifacts[{index}]: {source}")]
    Event {
        /// The event's place in the list.
        index: usize,
        /// What is wrong with it.
        source: ArtifactSpecError,
    },
    /// The flight duration is not a positive finite number of seconds.
    #[error("flight duration_s = {value} is not allowed: allowed above 0, up to {MAX_FLIGHT_S}")]
    Duration {
        /// The rejected duration, seconds.
        value: f64,
    },
}

/// One occurrence of an event on the timeline.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Scheduled {
    kind: ArtifactKind,
    start_s: f64,
    duration_s: f64,
    intensity: f32,
    region: Option<[f32; 4]>,
    occurrence: u32,
}

/// An artifact active in one frame, with what the synthesis needs to draw it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActiveArtifact {
    /// What it is.
    pub kind: ArtifactKind,
    /// Strength, 0 (invisible) to 1.
    pub intensity: f32,
    /// Where in the image, `[u0, v0, u1, v1]` fractions of width and height; `None` = anywhere.
    pub region: Option<[f32; 4]>,
    /// Stable id of the occurrence (its place on the schedule's timeline, events in list order
    /// and each event's occurrences in time order): seeds per-occurrence randomness so that
    /// bubbles and blobs keep their shape across the frames of one occurrence.
    pub occurrence: u32,
    /// How far through the occurrence the frame is, 0 at its start towards 1 at its end.
    pub phase: f32,
}

/// Resolved timeline: scripted events plus random occurrences drawn from the seed.
///
/// A scripted event is active on `[start_s, start_s + duration_s)`. A random event
/// (`rate_per_min`) is a Poisson process: start times with exponential gaps of mean
/// `60 / rate_per_min` seconds over `[0, duration_s)` of the flight, drawn from
/// `seed::stream(seed, "artifacts.schedule", event_index)`, each occurrence lasting the event's
/// `duration_s` (occurrences of one event may overlap).
#[derive(Clone, Debug, PartialEq)]
pub struct ArtifactSchedule {
    occurrences: Vec<Scheduled>,
}

impl ArtifactSchedule {
    /// Validates `events` (each field, and scripted starts before the end of the flight of
    /// `duration_s` seconds) and resolves the random ones with `seed`.
    pub fn new(
        events: &[ArtifactEvent],
        duration_s: f64,
        seed: u64,
    ) -> Result<Self, ArtifactError> {
        if !(duration_s.is_finite() && duration_s > 0.0 && duration_s <= MAX_FLIGHT_S) {
            return Err(ArtifactError::Duration { value: duration_s });
        }
        let mut occurrences = Vec::new();
        for (index, event) in events.iter().enumerate() {
            let err = |source| ArtifactError::Event { index, source };
            event.validate().map_err(err)?;
            event.check_within(duration_s).map_err(err)?;
            let mut push = |start_s: f64| {
                occurrences.push(Scheduled {
                    kind: event.kind,
                    start_s,
                    duration_s: event.duration_s,
                    intensity: event.intensity as f32,
                    region: event.region.map(|r| r.map(|x| x as f32)),
                    occurrence: occurrences.len() as u32,
                });
            };
            match event.occurrence() {
                Some(Occurrence::Scripted { start_s }) => push(start_s),
                Some(Occurrence::Random { rate_per_min }) => {
                    let mut rng = seed::stream(seed, "artifacts.schedule", index as u64);
                    let mean_gap_s = 60.0 / rate_per_min;
                    let mut t_s = 0.0;
                    loop {
                        // Exponential gap by inversion; `1 - u` is in (0, 1], so ln is finite.
                        let u: f64 = rng.random();
                        t_s += -mean_gap_s * (1.0 - u).ln();
                        if t_s >= duration_s {
                            break;
                        }
                        push(t_s);
                    }
                }
                // `validate` has rejected events without exactly one of the two.
                None => {}
            }
        }
        Ok(ArtifactSchedule { occurrences })
    }

    /// How many occurrences the timeline holds (scripted and random).
    pub fn occurrence_count(&self) -> usize {
        self.occurrences.len()
    }

    /// How many occurrences of `kind` the timeline holds.
    pub fn count_of(&self, kind: ArtifactKind) -> usize {
        self.occurrences.iter().filter(|o| o.kind == kind).count()
    }

    /// The artifacts active at `t_s` (start ≤ t < start + duration), sorted by kind (in
    /// [`ArtifactKind::ALL`] order) then occurrence id.
    pub fn active_at(&self, t_s: f64) -> Vec<ActiveArtifact> {
        let mut active: Vec<ActiveArtifact> = self
            .occurrences
            .iter()
            .filter(|o| t_s >= o.start_s && t_s < o.start_s + o.duration_s)
            .map(|o| ActiveArtifact {
                kind: o.kind,
                intensity: o.intensity,
                region: o.region,
                occurrence: o.occurrence,
                phase: (((t_s - o.start_s) / o.duration_s) as f32).clamp(0.0, 1.0),
            })
            .collect();
        active.sort_by_key(|a| (a.kind, a.occurrence));
        active
    }

    /// Exposure time for the frame at `t_s`: `base_shutter_s`, lengthened by an active
    /// MotionBlur event (intensity 1 = the whole frame interval `1 / fps`; the strongest active
    /// one wins). A non-positive or non-finite `fps` leaves the base shutter.
    pub fn shutter_s(&self, t_s: f64, base_shutter_s: f64, fps: f64) -> f64 {
        let base = if base_shutter_s.is_finite() {
            base_shutter_s.max(0.0)
        } else {
            0.0
        };
        if !(fps.is_finite() && fps > 0.0) {
            return base;
        }
        self.active_at(t_s)
            .iter()
            .filter(|a| a.kind == ArtifactKind::MotionBlur)
            .map(|a| f64::from(a.intensity) / fps)
            .fold(base, f64::max)
    }
}
