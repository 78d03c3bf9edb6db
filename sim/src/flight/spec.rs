//! The `[flight]` section: plain serde data, defaults and range checks.
//!
//! Every field but `kind` has a default, so a file can say as little as
//! `kind = "route"` and `route = ["Trachea", "RMB"]`. Defaults are the functions in [`defaults`];
//! the allowed ranges are in [`FlightSpec::validate`] and in `scenarios/README.md`.

use serde::{Deserialize, Serialize};

use crate::anatomy::{CENTRAL_NAMES, Lobe};

/// Which kind of flight to plan.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FlightKind {
    /// Follow the branches named in `route`, in order, from the first to the last.
    Route,
    /// Inspect every lobe in `survey_lobes` from one start in the trachea, the way a clinical
    /// airway inspection does: into each lobe (and its segments), back to the carina, on to the
    /// next.
    Survey,
}

/// How deep a survey goes into each lobe.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SurveyDepth {
    /// Into each lobar bronchus and back.
    Lobar,
    /// Into each segmental bronchus of each lobe and back (the clinical default).
    Segmental,
}

/// A scripted stop: the scope holds its place (tremor and breathing go on).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pause {
    /// When the pause begins, seconds from the start of the flight.
    pub start_s: f64,
    /// How long it lasts, seconds.
    pub duration_s: f64,
}

/// A scripted withdrawal: at `start_s` the scope pulls back to the carina at the distal end of
/// branch `to`, then enters the branches in `then` (or, if `then` is empty, goes back down the
/// route it came from).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Withdrawal {
    /// When the withdrawal begins, seconds from the start of the flight.
    pub start_s: f64,
    /// The branch whose distal carina the scope pulls back to; it must be one the flight has
    /// already passed through (checked against the airway by the planner).
    pub to: String,
    /// Pull-back speed along the centerline, millimetres per second.
    #[serde(default = "defaults::withdrawal_speed_mm_per_s")]
    pub speed_mm_per_s: f64,
    /// The route to take from that carina, starting with a daughter of `to`; empty means back
    /// down the original route.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub then: Vec<String>,
}

/// What a wall event does.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WallEventKind {
    /// The tip drifts towards the wall, down to `distance_mm` from it, and back.
    Approach,
    /// The tip touches the wall (the only time the camera may leave the lumen); renders red-out.
    Contact,
}

/// A scripted approach to, or contact with, the airway wall.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WallEvent {
    /// Approach or contact.
    pub kind: WallEventKind,
    /// When the tip starts moving towards the wall, seconds from the start of the flight.
    pub start_s: f64,
    /// Time from leaving the path to being back on it, seconds.
    pub duration_s: f64,
    /// Closest distance between lens and wall for an approach, millimetres (default
    /// [`defaults::approach_distance_mm`]); not allowed for a contact, whose distance is 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distance_mm: Option<f64>,
    /// Where the wall lies in the image, degrees clockwise from image up (−v); absent means a
    /// direction drawn from the scenario seed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub side_deg: Option<f64>,
}

/// Breathing: periodic motion of the anatomy relative to the scope.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Breathing {
    /// Peak displacement of the airway, millimetres; 0 switches breathing off.
    pub amplitude_mm: f64,
    /// Breaths per minute.
    pub rate_per_min: f64,
}

impl Default for Breathing {
    fn default() -> Self {
        Self {
            amplitude_mm: 0.0,
            rate_per_min: 15.0,
        }
    }
}

/// The `[flight]` section of a scenario: where the scope goes and how it is handled.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FlightSpec {
    /// `route` or `survey`.
    pub kind: FlightKind,
    /// Boyden branch names to follow, proximal to distal (kind `route` only): each lies below
    /// the one before it in the tree; unnamed branches between two names are followed.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub route: Vec<String>,
    /// Lobes a survey visits, in order (kind `survey` only; default all five, right lung first).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub survey_lobes: Option<Vec<Lobe>>,
    /// How deep a survey goes (kind `survey` only; default segmental).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub survey_depth: Option<SurveyDepth>,
    /// Where the flight begins: distance along the first branch's centerline from its proximal
    /// end, millimetres.
    #[serde(default = "defaults::start_mm")]
    pub start_mm: f64,
    /// Length of the flight, seconds. With neither this nor `frames`, the flight lasts until the
    /// route (or survey) is done; when it is done earlier, the scope holds still at the end.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub duration_s: Option<f64>,
    /// Length of the flight in frames at the camera's fps (instead of `duration_s`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frames: Option<u32>,
    /// Mean insertion speed along the centerline, millimetres per second.
    #[serde(default = "defaults::insertion_speed_mm_per_s")]
    pub insertion_speed_mm_per_s: f64,
    /// Smooth seeded variation of the insertion speed, as a fraction of it (0 = constant).
    #[serde(default = "defaults::speed_variation")]
    pub speed_variation: f64,
    /// Largest distance of the scope from the centerline, as a fraction of the local lumen
    /// radius.
    #[serde(default = "defaults::centerline_offset_fraction")]
    pub centerline_offset_fraction: f64,
    /// Roll of the scope about its axis at the start, degrees.
    #[serde(default)]
    pub roll_deg: f64,
    /// Amplitude of slow seeded roll changes on the way, degrees.
    #[serde(default = "defaults::roll_wander_deg")]
    pub roll_wander_deg: f64,
    /// Largest one-plane tip bend used to look into the next branch, degrees.
    #[serde(default = "defaults::tip_bend_max_deg")]
    pub tip_bend_max_deg: f64,
    /// The view aims at the centerline point this far ahead, millimetres.
    #[serde(default = "defaults::look_ahead_mm")]
    pub look_ahead_mm: f64,
    /// Hand-tremor amplitude at the tip, millimetres (0 = a steady hand).
    #[serde(default = "defaults::tremor_amplitude_mm")]
    pub tremor_amplitude_mm: f64,
    /// Dominant hand-tremor frequency, hertz (physiological tremor is 8–12 Hz).
    #[serde(default = "defaults::tremor_frequency_hz")]
    pub tremor_frequency_hz: f64,
    /// Time spent looking around at each carina on the way, seconds (0 = never).
    #[serde(default)]
    pub look_around_s: f64,
    /// How far the tip swings when looking around, degrees.
    #[serde(default = "defaults::look_around_deg")]
    pub look_around_deg: f64,
    /// Scripted pauses.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub pauses: Vec<Pause>,
    /// Scripted withdrawals and re-entries (kind `route` only; a survey plans its own).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub withdrawals: Vec<Withdrawal>,
    /// Scripted wall approaches and contacts.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub wall_events: Vec<WallEvent>,
    /// Breathing motion (off by default).
    #[serde(default)]
    pub breathing: Breathing,
}

/// The defaults of every optional flight field, as functions so that serde and the docs share
/// them.
pub mod defaults {
    use crate::anatomy::Lobe;

    use super::SurveyDepth;

    /// `start_mm`: a little way into the first branch, clear of its entrance.
    pub fn start_mm() -> f64 {
        10.0
    }
    /// `insertion_speed_mm_per_s`: a calm advance.
    pub fn insertion_speed_mm_per_s() -> f64 {
        5.0
    }
    /// `speed_variation`.
    pub fn speed_variation() -> f64 {
        0.2
    }
    /// `centerline_offset_fraction`.
    pub fn centerline_offset_fraction() -> f64 {
        0.25
    }
    /// `roll_wander_deg`.
    pub fn roll_wander_deg() -> f64 {
        10.0
    }
    /// `tip_bend_max_deg`.
    pub fn tip_bend_max_deg() -> f64 {
        60.0
    }
    /// `look_ahead_mm`.
    pub fn look_ahead_mm() -> f64 {
        15.0
    }
    /// `tremor_amplitude_mm`.
    pub fn tremor_amplitude_mm() -> f64 {
        0.2
    }
    /// `tremor_frequency_hz`: the middle of the physiological 8–12 Hz band's lower half.
    pub fn tremor_frequency_hz() -> f64 {
        8.0
    }
    /// `look_around_deg`.
    pub fn look_around_deg() -> f64 {
        30.0
    }
    /// `withdrawals[].speed_mm_per_s`: pulling back is faster than advancing.
    pub fn withdrawal_speed_mm_per_s() -> f64 {
        10.0
    }
    /// `wall_events[].distance_mm` for an approach.
    pub fn approach_distance_mm() -> f64 {
        1.0
    }
    /// `survey_lobes`: every lobe, right lung first.
    pub fn survey_lobes() -> Vec<Lobe> {
        Lobe::ALL.to_vec()
    }
    /// `survey_depth`.
    pub fn survey_depth() -> SurveyDepth {
        SurveyDepth::Segmental
    }
}

/// Why a flight description is not allowed. Field names are relative to `[flight]`
/// (`tremor_amplitude_mm`, `withdrawals[1].to`, `route[2]`).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum FlightSpecError {
    /// A value outside its allowed range or set.
    #[error("flight field `{field}` = {value} is not allowed: allowed {allowed}")]
    Invalid {
        /// The field, relative to `[flight]`.
        field: String,
        /// The rejected value, as written.
        value: String,
        /// What is allowed.
        allowed: String,
    },
    /// Two fields that cannot be given together.
    #[error("flight fields `{field}` and `{other}` cannot be combined: {reason}")]
    Conflict {
        /// The field that was rejected, relative to `[flight]`.
        field: String,
        /// The field it conflicts with, relative to `[flight]`.
        other: String,
        /// Why, and what to do instead.
        reason: String,
    },
}

/// Longest flight, seconds (two hours: longer than any real procedure).
const MAX_DURATION_S: f64 = 7200.0;
/// Most branches in one route or re-entry list.
const MAX_ROUTE_LEN: usize = 64;

/// Whether `name` is one of the template's Boyden segmental bronchi (`RB1`, `LB7+8`), whose
/// daughters are named as subsegments.
fn is_segment(name: &str) -> bool {
    (name.starts_with("RB") || name.starts_with("LB")) && CENTRAL_NAMES.contains(&name)
}

/// Whether `name` is spelled like a branch a grown airway names: one of
/// [`CENTRAL_NAMES`] (trachea, main, lobar, division and segmental bronchi) or a segment's
/// subsegment (`RB1a`, `LB1+2c`). Whether the airway of a run actually has it, and whether a
/// route's names follow one another, is the planner's check.
pub fn is_branch_name(name: &str) -> bool {
    CENTRAL_NAMES.contains(&name) || name.strip_suffix(['a', 'b', 'c']).is_some_and(is_segment)
}

/// Human-readable form of [`is_branch_name`]'s grammar, for error messages.
fn branch_names_allowed() -> String {
    format!(
        "a Boyden name ({}) or a segment with a subsegment letter a, b or c (RB1a)",
        CENTRAL_NAMES.join(", ")
    )
}

fn invalid(field: impl Into<String>, value: impl ToString, allowed: &str) -> FlightSpecError {
    FlightSpecError::Invalid {
        field: field.into(),
        value: value.to_string(),
        allowed: allowed.to_owned(),
    }
}

/// `lo <= v <= hi`, and finite.
fn range(field: &str, v: f64, lo: f64, hi: f64) -> Result<(), FlightSpecError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(invalid(field, v, &format!("{lo} to {hi}")))
    }
}

/// `0 < v <= hi`, and finite.
fn positive(field: &str, v: f64, hi: f64) -> Result<(), FlightSpecError> {
    if v.is_finite() && v > 0.0 && v <= hi {
        Ok(())
    } else {
        Err(invalid(field, v, &format!("above 0, up to {hi}")))
    }
}

/// A non-empty list of valid branch names with no name twice in a row.
fn branch_list(field: &str, names: &[String]) -> Result<(), FlightSpecError> {
    if names.len() > MAX_ROUTE_LEN {
        return Err(invalid(
            field,
            format!("a list of {} names", names.len()),
            &format!("at most {MAX_ROUTE_LEN} names"),
        ));
    }
    for (i, name) in names.iter().enumerate() {
        if !is_branch_name(name) {
            return Err(invalid(
                format!("{field}[{i}]"),
                format!("{name:?}"),
                &branch_names_allowed(),
            ));
        }
        if i > 0 && names[i - 1] == *name {
            return Err(invalid(
                format!("{field}[{i}]"),
                format!("{name:?}"),
                "a different branch than the one before it (each name is a step along the tree)",
            ));
        }
    }
    Ok(())
}

impl FlightSpec {
    /// A flight of the given kind with every other field at its default (an empty route).
    pub fn new(kind: FlightKind) -> Self {
        Self {
            kind,
            route: Vec::new(),
            survey_lobes: None,
            survey_depth: None,
            start_mm: defaults::start_mm(),
            duration_s: None,
            frames: None,
            insertion_speed_mm_per_s: defaults::insertion_speed_mm_per_s(),
            speed_variation: defaults::speed_variation(),
            centerline_offset_fraction: defaults::centerline_offset_fraction(),
            roll_deg: 0.0,
            roll_wander_deg: defaults::roll_wander_deg(),
            tip_bend_max_deg: defaults::tip_bend_max_deg(),
            look_ahead_mm: defaults::look_ahead_mm(),
            tremor_amplitude_mm: defaults::tremor_amplitude_mm(),
            tremor_frequency_hz: defaults::tremor_frequency_hz(),
            look_around_s: 0.0,
            look_around_deg: defaults::look_around_deg(),
            pauses: Vec::new(),
            withdrawals: Vec::new(),
            wall_events: Vec::new(),
            breathing: Breathing::default(),
        }
    }

    /// The lobes a survey visits, defaults applied.
    pub fn survey_lobes(&self) -> Vec<Lobe> {
        self.survey_lobes
            .clone()
            .unwrap_or_else(defaults::survey_lobes)
    }

    /// How deep a survey goes, defaults applied.
    pub fn survey_depth(&self) -> SurveyDepth {
        self.survey_depth.unwrap_or_else(defaults::survey_depth)
    }

    /// The flight's fixed length in seconds at `fps` frames per second, if it has one
    /// (`duration_s`, or `frames / fps`); `None` when it lasts until the route is done.
    pub fn fixed_duration_s(&self, fps: f64) -> Option<f64> {
        match (self.duration_s, self.frames) {
            (Some(d), _) => Some(d),
            (None, Some(n)) if fps > 0.0 => Some(f64::from(n) / fps),
            _ => None,
        }
    }

    /// Checks every field against its documented range and the combinations that make sense.
    /// Branch names are checked for spelling only ([`is_branch_name`]); whether the airway has
    /// them is the planner's check.
    pub fn validate(&self) -> Result<(), FlightSpecError> {
        match self.kind {
            FlightKind::Route => {
                if self.route.is_empty() {
                    return Err(invalid(
                        "route",
                        "[]",
                        "a non-empty list of branch names for kind = \"route\", e.g. \
                         [\"Trachea\", \"RMB\", \"RIB\"]",
                    ));
                }
                branch_list("route", &self.route)?;
                for (field, given) in [
                    ("survey_lobes", self.survey_lobes.is_some()),
                    ("survey_depth", self.survey_depth.is_some()),
                ] {
                    if given {
                        return Err(FlightSpecError::Conflict {
                            field: field.to_owned(),
                            other: "kind".to_owned(),
                            reason: format!(
                                "`{field}` is for kind = \"survey\"; remove it or set \
                                 kind = \"survey\""
                            ),
                        });
                    }
                }
            }
            FlightKind::Survey => {
                for (field, given) in [
                    ("route", !self.route.is_empty()),
                    ("withdrawals", !self.withdrawals.is_empty()),
                ] {
                    if given {
                        return Err(FlightSpecError::Conflict {
                            field: field.to_owned(),
                            other: "kind".to_owned(),
                            reason: format!(
                                "a survey plans its own path through every lobe, so `{field}` \
                                 is for kind = \"route\" only"
                            ),
                        });
                    }
                }
                if let Some(lobes) = &self.survey_lobes {
                    if lobes.is_empty() {
                        return Err(invalid(
                            "survey_lobes",
                            "[]",
                            "a non-empty list of distinct lobes from RUL, RML, RLL, LUL, LLL",
                        ));
                    }
                    for (i, lobe) in lobes.iter().enumerate() {
                        if lobes[..i].contains(lobe) {
                            return Err(invalid(
                                format!("survey_lobes[{i}]"),
                                format!("{:?}", lobe.as_str()),
                                "each lobe at most once",
                            ));
                        }
                    }
                }
            }
        }
        range("start_mm", self.start_mm, 0.0, 300.0)?;
        if let (Some(_), Some(_)) = (self.duration_s, self.frames) {
            return Err(FlightSpecError::Conflict {
                field: "frames".to_owned(),
                other: "duration_s".to_owned(),
                reason: "give the flight's length once, in seconds or in frames".to_owned(),
            });
        }
        if let Some(d) = self.duration_s {
            positive("duration_s", d, MAX_DURATION_S)?;
        }
        if let Some(n) = self.frames
            && !(1..=1_000_000).contains(&n)
        {
            return Err(invalid("frames", n, "1 to 1000000"));
        }
        positive(
            "insertion_speed_mm_per_s",
            self.insertion_speed_mm_per_s,
            50.0,
        )?;
        range("speed_variation", self.speed_variation, 0.0, 1.0)?;
        range(
            "centerline_offset_fraction",
            self.centerline_offset_fraction,
            0.0,
            0.8,
        )?;
        range("roll_deg", self.roll_deg, -180.0, 180.0)?;
        range("roll_wander_deg", self.roll_wander_deg, 0.0, 180.0)?;
        // REFERENCE.md: the tip bends 180–210° up and 130° down.
        range("tip_bend_max_deg", self.tip_bend_max_deg, 0.0, 210.0)?;
        range("look_ahead_mm", self.look_ahead_mm, 1.0, 100.0)?;
        range("tremor_amplitude_mm", self.tremor_amplitude_mm, 0.0, 3.0)?;
        range("tremor_frequency_hz", self.tremor_frequency_hz, 0.5, 20.0)?;
        range("look_around_s", self.look_around_s, 0.0, 30.0)?;
        range("look_around_deg", self.look_around_deg, 0.0, 90.0)?;
        for (i, p) in self.pauses.iter().enumerate() {
            range(
                &format!("pauses[{i}].start_s"),
                p.start_s,
                0.0,
                MAX_DURATION_S,
            )?;
            positive(&format!("pauses[{i}].duration_s"), p.duration_s, 600.0)?;
        }
        for (i, w) in self.withdrawals.iter().enumerate() {
            let at = |f: &str| format!("withdrawals[{i}].{f}");
            range(&at("start_s"), w.start_s, 0.0, MAX_DURATION_S)?;
            if i > 0 && w.start_s <= self.withdrawals[i - 1].start_s {
                return Err(invalid(
                    at("start_s"),
                    w.start_s,
                    &format!(
                        "a time after the previous withdrawal's start_s ({}): withdrawals run \
                         in the order they are written",
                        self.withdrawals[i - 1].start_s
                    ),
                ));
            }
            if !is_branch_name(&w.to) {
                return Err(invalid(
                    at("to"),
                    format!("{:?}", w.to),
                    &branch_names_allowed(),
                ));
            }
            positive(&at("speed_mm_per_s"), w.speed_mm_per_s, 100.0)?;
            branch_list(&at("then"), &w.then)?;
        }
        for (i, e) in self.wall_events.iter().enumerate() {
            let at = |f: &str| format!("wall_events[{i}].{f}");
            range(&at("start_s"), e.start_s, 0.0, MAX_DURATION_S)?;
            positive(&at("duration_s"), e.duration_s, 60.0)?;
            match (e.kind, e.distance_mm) {
                (WallEventKind::Approach, Some(d)) => range(&at("distance_mm"), d, 0.2, 10.0)?,
                (WallEventKind::Contact, Some(_)) => {
                    return Err(FlightSpecError::Conflict {
                        field: at("distance_mm"),
                        other: at("kind"),
                        reason: "a contact touches the wall (distance 0); distance_mm is for \
                                 kind = \"approach\""
                            .to_owned(),
                    });
                }
                (_, None) => {}
            }
            if let Some(side) = e.side_deg {
                range(&at("side_deg"), side, 0.0, 360.0)?;
            }
        }
        range(
            "breathing.amplitude_mm",
            self.breathing.amplitude_mm,
            0.0,
            20.0,
        )?;
        range(
            "breathing.rate_per_min",
            self.breathing.rate_per_min,
            4.0,
            40.0,
        )?;
        Ok(())
    }

    /// Checks that every scripted event starts before the end of a flight that lasts
    /// `duration_s` seconds: an event after the end would silently never happen.
    pub fn check_events_within(&self, duration_s: f64) -> Result<(), FlightSpecError> {
        let allowed = format!("a time before the end of the flight ({duration_s} s)");
        let starts = self
            .pauses
            .iter()
            .enumerate()
            .map(|(i, p)| (format!("pauses[{i}].start_s"), p.start_s))
            .chain(
                self.withdrawals
                    .iter()
                    .enumerate()
                    .map(|(i, w)| (format!("withdrawals[{i}].start_s"), w.start_s)),
            )
            .chain(
                self.wall_events
                    .iter()
                    .enumerate()
                    .map(|(i, e)| (format!("wall_events[{i}].start_s"), e.start_s)),
            );
        for (field, start_s) in starts {
            if start_s >= duration_s {
                return Err(invalid(field, start_s, &allowed));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn route(names: &[&str]) -> FlightSpec {
        let mut f = FlightSpec::new(FlightKind::Route);
        f.route = names.iter().map(|s| (*s).to_owned()).collect();
        f
    }

    fn field_of(err: FlightSpecError) -> String {
        match err {
            FlightSpecError::Invalid { field, .. } | FlightSpecError::Conflict { field, .. } => {
                field
            }
        }
    }

    #[test]
    fn branch_name_grammar() {
        for ok in [
            "Trachea", "RMB", "LUL-UD", "Lingula", "RB10", "LB1+2", "LB1+2c", "RB9a",
        ] {
            assert!(is_branch_name(ok), "{ok}");
        }
        for bad in [
            "", "trachea", "RB11", "RB1d", "RB1aa", "RMBa", "LB1", "LB2", " RMB",
        ] {
            assert!(!is_branch_name(bad), "{bad:?}");
        }
    }

    #[test]
    fn defaults_are_valid() {
        route(&["Trachea", "RMB", "RIB", "RLL", "RB9"])
            .validate()
            .expect("default route flight");
        FlightSpec::new(FlightKind::Survey)
            .validate()
            .expect("default survey");
    }

    #[test]
    fn route_errors_name_the_entry() {
        let err = route(&["Trachea", "RMB", "RBX"])
            .validate()
            .expect_err("bad");
        assert_eq!(field_of(err), "route[2]");
        let err = route(&["Trachea", "Trachea"])
            .validate()
            .expect_err("twice");
        assert_eq!(field_of(err), "route[1]");
        let err = route(&[]).validate().expect_err("empty");
        assert_eq!(field_of(err), "route");
        let mut f = route(&["Trachea"]);
        f.survey_depth = Some(SurveyDepth::Lobar);
        assert_eq!(
            field_of(f.validate().expect_err("survey field")),
            "survey_depth"
        );
    }

    #[test]
    fn survey_rejects_route_fields() {
        let mut f = FlightSpec::new(FlightKind::Survey);
        f.route = vec!["Trachea".to_owned()];
        assert_eq!(field_of(f.validate().expect_err("route")), "route");
        let mut f = FlightSpec::new(FlightKind::Survey);
        f.survey_lobes = Some(vec![Lobe::RUL, Lobe::RUL]);
        assert_eq!(
            field_of(f.validate().expect_err("twice")),
            "survey_lobes[1]"
        );
    }

    #[test]
    fn ranges_and_conflicts() {
        let mut f = route(&["Trachea"]);
        f.tremor_amplitude_mm = 4.0;
        assert_eq!(
            field_of(f.validate().expect_err("tremor")),
            "tremor_amplitude_mm"
        );
        let mut f = route(&["Trachea"]);
        f.insertion_speed_mm_per_s = f64::NAN;
        assert_eq!(
            field_of(f.validate().expect_err("NaN")),
            "insertion_speed_mm_per_s"
        );
        let mut f = route(&["Trachea"]);
        f.duration_s = Some(5.0);
        f.frames = Some(75);
        assert_eq!(field_of(f.validate().expect_err("both")), "frames");
        let mut f = route(&["Trachea"]);
        f.wall_events.push(WallEvent {
            kind: WallEventKind::Contact,
            start_s: 1.0,
            duration_s: 0.5,
            distance_mm: Some(1.0),
            side_deg: None,
        });
        assert_eq!(
            field_of(f.validate().expect_err("contact distance")),
            "wall_events[0].distance_mm"
        );
        let mut f = route(&["Trachea", "RMB", "RIB"]);
        for start_s in [3.0, 2.0] {
            f.withdrawals.push(Withdrawal {
                start_s,
                to: "RMB".to_owned(),
                speed_mm_per_s: 10.0,
                then: Vec::new(),
            });
        }
        assert_eq!(
            field_of(f.validate().expect_err("out of order")),
            "withdrawals[1].start_s"
        );
        let mut f = route(&["Trachea"]);
        f.breathing.rate_per_min = 100.0;
        assert_eq!(
            field_of(f.validate().expect_err("breathing")),
            "breathing.rate_per_min"
        );
    }

    #[test]
    fn events_must_start_before_the_end() {
        let mut f = route(&["Trachea"]);
        f.pauses.push(Pause {
            start_s: 4.0,
            duration_s: 1.0,
        });
        f.check_events_within(5.0).expect("inside");
        assert_eq!(
            field_of(f.check_events_within(4.0).expect_err("at the end")),
            "pauses[0].start_s"
        );
        f.frames = Some(30);
        assert_eq!(f.fixed_duration_s(15.0), Some(2.0));
    }
}
