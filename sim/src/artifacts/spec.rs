//! The `[[artifacts]]` events: plain serde data and range checks.

use serde::{Deserialize, Serialize};

/// The artifact classes (EAD2019's, plus the camera's own defects).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ArtifactKind {
    /// Air bubbles on the wall and near the lens: bright rims, refraction-like distortion.
    Bubbles,
    /// Mucus and fluid on the lens: translucent blobs, strings and smears.
    Mucus,
    /// Longer exposure: the frame accumulates sub-frames along the true motion.
    MotionBlur,
    /// Specular saturation: wet-wall highlights that clip to white.
    Specular,
    /// Too much light: the image washes out.
    Overexposure,
    /// Too little light: the image sinks into noise and black.
    Underexposure,
    /// The wall is closer than the lens can focus.
    Defocus,
    /// Contact with the wall: the view turns red.
    RedOut,
    /// Sensor noise.
    Noise,
    /// Video compression: blocks and ringing.
    Compression,
}

impl ArtifactKind {
    /// Every kind, in mask-bit order.
    pub const ALL: [ArtifactKind; 10] = [
        ArtifactKind::Bubbles,
        ArtifactKind::Mucus,
        ArtifactKind::MotionBlur,
        ArtifactKind::Specular,
        ArtifactKind::Overexposure,
        ArtifactKind::Underexposure,
        ArtifactKind::Defocus,
        ArtifactKind::RedOut,
        ArtifactKind::Noise,
        ArtifactKind::Compression,
    ];

    /// The kind's name as written in scenario files and `frames.jsonl`.
    pub fn as_str(self) -> &'static str {
        match self {
            ArtifactKind::Bubbles => "bubbles",
            ArtifactKind::Mucus => "mucus",
            ArtifactKind::MotionBlur => "motion_blur",
            ArtifactKind::Specular => "specular",
            ArtifactKind::Overexposure => "overexposure",
            ArtifactKind::Underexposure => "underexposure",
            ArtifactKind::Defocus => "defocus",
            ArtifactKind::RedOut => "red_out",
            ArtifactKind::Noise => "noise",
            ArtifactKind::Compression => "compression",
        }
    }

    /// The kind's bit in a frame's 16-bit artifact mask (`masks/000000.png`): `1 << n` where n
    /// is the kind's place in [`ArtifactKind::ALL`]. Fixed here so that writers and loaders
    /// agree.
    pub fn mask_bit(self) -> u16 {
        let index = ArtifactKind::ALL
            .iter()
            .position(|k| *k == self)
            .unwrap_or_default();
        1 << index
    }

    /// Whether an event of this kind may be limited to a `region` of the image. Motion blur
    /// follows the camera's motion and compression works on the whole frame, so neither can.
    pub fn takes_region(self) -> bool {
        !matches!(self, ArtifactKind::MotionBlur | ArtifactKind::Compression)
    }
}

/// One `[[artifacts]]` entry: an artifact that happens once at a scripted time, or again and
/// again at random times.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArtifactEvent {
    /// What happens.
    pub kind: ArtifactKind,
    /// When it begins, seconds from the start of the flight (a scripted event). Give this or
    /// `rate_per_min`, not both.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_s: Option<f64>,
    /// How long it lasts, seconds (for random events: each occurrence).
    pub duration_s: f64,
    /// Strength from 0 (invisible) to 1 (as strong as the kind gets). For `motion_blur`, 1
    /// keeps the shutter open for the whole frame interval.
    #[serde(default = "default_intensity")]
    pub intensity: f64,
    /// Where in the image: `[u0, v0, u1, v1]` as fractions of the width and height (0 = left or
    /// top edge, 1 = right or bottom edge); absent means wherever the kind naturally appears.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub region: Option<[f64; 4]>,
    /// Random occurrence instead of a scripted start: mean occurrences per minute, with start
    /// times drawn from the scenario seed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rate_per_min: Option<f64>,
}

/// The default `intensity`: clearly visible, not overwhelming.
fn default_intensity() -> f64 {
    0.5
}

/// When an event happens, once its fields have been checked.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Occurrence {
    /// Once, from `start_s` for the event's duration.
    Scripted {
        /// Start, seconds from the start of the flight.
        start_s: f64,
    },
    /// At random times, `rate_per_min` times a minute on average.
    Random {
        /// Mean occurrences per minute.
        rate_per_min: f64,
    },
}

/// Why an artifact event is not allowed. Field names are relative to the event (`region`,
/// `start_s`).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ArtifactSpecError {
    /// A value outside its allowed range or set.
    #[error("artifact field `{field}` = {value} is not allowed: allowed {allowed}")]
    Invalid {
        /// The field, relative to the event.
        field: String,
        /// The rejected value, as written.
        value: String,
        /// What is allowed.
        allowed: String,
    },
    /// Two fields that cannot be given together.
    #[error("artifact fields `{field}` and `{other}` cannot be combined: {reason}")]
    Conflict {
        /// The field that was rejected, relative to the event.
        field: String,
        /// The field it conflicts with.
        other: String,
        /// Why, and what to do instead.
        reason: String,
    },
}

fn invalid(field: &str, value: impl ToString, allowed: &str) -> ArtifactSpecError {
    ArtifactSpecError::Invalid {
        field: field.to_owned(),
        value: value.to_string(),
        allowed: allowed.to_owned(),
    }
}

/// `lo <= v <= hi`, and finite.
fn range(field: &str, v: f64, lo: f64, hi: f64) -> Result<(), ArtifactSpecError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(invalid(field, v, &format!("{lo} to {hi}")))
    }
}

/// `0 < v <= hi`, and finite.
fn positive(field: &str, v: f64, hi: f64) -> Result<(), ArtifactSpecError> {
    if v.is_finite() && v > 0.0 && v <= hi {
        Ok(())
    } else {
        Err(invalid(field, v, &format!("above 0, up to {hi}")))
    }
}

impl ArtifactEvent {
    /// A scripted event at `start_s` for `duration_s`, intensity at its default, no region.
    pub fn scripted(kind: ArtifactKind, start_s: f64, duration_s: f64) -> Self {
        Self {
            kind,
            start_s: Some(start_s),
            duration_s,
            intensity: default_intensity(),
            region: None,
            rate_per_min: None,
        }
    }

    /// When the event happens; `None` if it has neither or both of `start_s` and
    /// `rate_per_min` (which [`ArtifactEvent::validate`] rejects).
    pub fn occurrence(&self) -> Option<Occurrence> {
        match (self.start_s, self.rate_per_min) {
            (Some(start_s), None) => Some(Occurrence::Scripted { start_s }),
            (None, Some(rate_per_min)) => Some(Occurrence::Random { rate_per_min }),
            _ => None,
        }
    }

    /// Checks every field against its documented range.
    pub fn validate(&self) -> Result<(), ArtifactSpecError> {
        match (self.start_s, self.rate_per_min) {
            (Some(start_s), None) => range("start_s", start_s, 0.0, 7200.0)?,
            (None, Some(rate)) => positive("rate_per_min", rate, 600.0)?,
            (None, None) => {
                return Err(invalid(
                    "start_s",
                    "nothing",
                    "a start time in seconds (a scripted event) or `rate_per_min` (random \
                     occurrence)",
                ));
            }
            (Some(_), Some(_)) => {
                return Err(ArtifactSpecError::Conflict {
                    field: "rate_per_min".to_owned(),
                    other: "start_s".to_owned(),
                    reason: "an event is either scripted (start_s) or random (rate_per_min)"
                        .to_owned(),
                });
            }
        }
        positive("duration_s", self.duration_s, 7200.0)?;
        range("intensity", self.intensity, 0.0, 1.0)?;
        if let Some(region) = self.region {
            if !self.kind.takes_region() {
                return Err(ArtifactSpecError::Conflict {
                    field: "region".to_owned(),
                    other: "kind".to_owned(),
                    reason: format!(
                        "{} acts on the whole frame; remove `region`",
                        self.kind.as_str()
                    ),
                });
            }
            let written = format!("{region:?}");
            let in_unit = region
                .iter()
                .all(|x| x.is_finite() && (0.0..=1.0).contains(x));
            let [u0, v0, u1, v1] = region;
            if !in_unit || u0 >= u1 || v0 >= v1 {
                return Err(invalid(
                    "region",
                    written,
                    "[u0, v0, u1, v1], fractions of the image from 0 to 1 with u0 < u1 and \
                     v0 < v1",
                ));
            }
        }
        Ok(())
    }

    /// Checks that a scripted event starts before the end of a flight that lasts `duration_s`
    /// seconds: an event after the end would silently never happen.
    pub fn check_within(&self, duration_s: f64) -> Result<(), ArtifactSpecError> {
        match self.start_s {
            Some(start_s) if start_s >= duration_s => Err(invalid(
                "start_s",
                start_s,
                &format!("a time before the end of the flight ({duration_s} s)"),
            )),
            _ => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field_of(err: ArtifactSpecError) -> String {
        match err {
            ArtifactSpecError::Invalid { field, .. }
            | ArtifactSpecError::Conflict { field, .. } => field,
        }
    }

    #[test]
    fn names_and_mask_bits_are_distinct() {
        let mut bits = 0u16;
        for kind in ArtifactKind::ALL {
            assert_eq!(bits & kind.mask_bit(), 0, "{kind:?}");
            bits |= kind.mask_bit();
            // The serde name is the one `as_str` documents.
            let json = serde_json::to_string(&kind).expect("serialise");
            assert_eq!(json, format!("\"{}\"", kind.as_str()));
        }
        assert_eq!(bits, 0b11_1111_1111);
    }

    #[test]
    fn timing_is_scripted_or_random() {
        let mut e = ArtifactEvent::scripted(ArtifactKind::Bubbles, 1.0, 2.0);
        e.validate().expect("scripted");
        assert_eq!(e.occurrence(), Some(Occurrence::Scripted { start_s: 1.0 }));
        e.rate_per_min = Some(3.0);
        assert_eq!(field_of(e.validate().expect_err("both")), "rate_per_min");
        e.start_s = None;
        e.validate().expect("random");
        e.rate_per_min = None;
        assert_eq!(field_of(e.validate().expect_err("neither")), "start_s");
    }

    #[test]
    fn regions_are_checked() {
        let mut e = ArtifactEvent::scripted(ArtifactKind::Mucus, 0.0, 1.0);
        e.region = Some([0.1, 0.2, 0.6, 0.9]);
        e.validate().expect("good region");
        for bad in [
            [0.5, 0.2, 0.4, 0.9],
            [0.1, 0.2, 1.5, 0.9],
            [0.1, f64::NAN, 0.6, 0.9],
        ] {
            e.region = Some(bad);
            assert_eq!(field_of(e.validate().expect_err("bad region")), "region");
        }
        let mut e = ArtifactEvent::scripted(ArtifactKind::MotionBlur, 0.0, 1.0);
        e.region = Some([0.1, 0.2, 0.6, 0.9]);
        assert_eq!(field_of(e.validate().expect_err("blur region")), "region");
    }

    #[test]
    fn ranges() {
        let mut e = ArtifactEvent::scripted(ArtifactKind::Noise, 0.0, 1.0);
        e.intensity = 1.5;
        assert_eq!(field_of(e.validate().expect_err("intensity")), "intensity");
        let mut e = ArtifactEvent::scripted(ArtifactKind::Noise, 1.0, 0.0);
        assert_eq!(field_of(e.validate().expect_err("duration")), "duration_s");
        e.duration_s = 1.0;
        e.check_within(1.0).expect_err("at the end");
        e.check_within(1.5).expect("before the end");
    }
}
