//! The flight planner: a [`FlightSpec`] and an [`Airway`] become a continuous scope trajectory.
//! The model is described in the module docs of [`crate::flight`].

use std::collections::VecDeque;

use glam::{Mat3, Quat, Vec3};
use rand::Rng;

use super::curve::{CurvePoint, Curves};
use super::spec::{FlightKind, FlightSpec, FlightSpecError, SurveyDepth, WallEventKind};
use crate::airway::Airway;
use crate::anatomy::{BranchId, CENTRAL_NAMES, Lobe};
use crate::pose::Pose;
use crate::seed;

/// The planner keeps the lens at least this far from the wall, millimetres, except during
/// scripted wall events: half a millimetre of room plus the bronchoscope camera's near plane
/// (0.1 mm), so no frame clips the wall.
pub const WALL_MARGIN_MM: f32 = 0.6;

/// Rate of the planner's internal timeline, steps per second: fine enough that linear
/// interpolation between steps is smooth for motion blur at any camera rate.
pub const TIMELINE_HZ: f64 = 200.0;

/// Time the scope rests at a carina when it changes from one leg to another (after a
/// withdrawal, between survey targets), seconds: the tip turns from the old branch towards
/// the new one meanwhile.
pub const SWITCH_DWELL_S: f64 = 1.0;

/// Length of the shaft behind the tip whose direction the tip bends from, millimetres.
const SHAFT_MM: f64 = 6.0;
/// Longest flight the planner makes, seconds (the spec's own limit).
const MAX_DURATION_S: f64 = 7200.0;
/// Highest frame rate accepted, frames per second.
const MAX_FPS: f64 = 1000.0;
/// Time to reach cruising speed from rest, seconds.
const ACCEL_TIME_S: f64 = 0.4;
/// How far a wall contact tilts the lens towards the wall, radians (capped by the tip bend).
const CONTACT_TILT_RAD: f32 = std::f32::consts::FRAC_PI_4;
/// Fractions of a wall event's duration: moving in until `IN`, at the wall until `OUT`.
const WALL_IN: f64 = 0.35;
const WALL_OUT: f64 = 0.65;

/// Why a flight could not be planned. Field names are relative to `[flight]`.
#[derive(Debug, thiserror::Error)]
pub enum FlightError {
    /// The spec breaks a documented range or combination.
    #[error(transparent)]
    Spec(#[from] FlightSpecError),
    /// A value the planner cannot use with this airway or frame rate.
    #[error("flight field `{field}` = {value} is not allowed: allowed {allowed}")]
    Invalid {
        /// The field, relative to `[flight]` (or `fps`).
        field: String,
        /// The rejected value.
        value: String,
        /// What is allowed.
        allowed: String,
    },
    /// A branch name that this airway does not have.
    #[error("flight field `{field}` = {name:?} names no branch of this airway")]
    UnknownBranch {
        /// The field, e.g. `route[3]` or `withdrawals[0].then[1]`.
        field: String,
        /// The name given.
        name: String,
    },
    /// A branch that does not lie below the one before it.
    #[error(
        "flight field `{field}` = {name:?} does not lie below {previous:?} in this airway's tree: \
         each name must be a descendant of the one before it"
    )]
    NotBelow {
        /// The field, e.g. `route[3]`.
        field: String,
        /// The name given.
        name: String,
        /// The branch it should lie below.
        previous: String,
    },
    /// A withdrawal to a carina the scope has not passed when the withdrawal starts.
    #[error("flight field `{field}` = {name:?} cannot be withdrawn to: {reason}")]
    NotPassed {
        /// The field, e.g. `withdrawals[0].to`.
        field: String,
        /// The name given.
        name: String,
        /// Where the scope is instead.
        reason: String,
    },
}

impl FlightError {
    /// The field a planning error is about, relative to `[flight]` (`fps` is the camera's), so
    /// that a caller holding the scenario file can point at its line; `None` for the spec's own
    /// range checks, which scenario validation reports with their place already.
    pub fn field(&self) -> Option<&str> {
        match self {
            FlightError::Spec(_) => None,
            FlightError::Invalid { field, .. }
            | FlightError::UnknownBranch { field, .. }
            | FlightError::NotBelow { field, .. }
            | FlightError::NotPassed { field, .. } => Some(field),
        }
    }
}

/// One pose of a flight.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FlightSample {
    /// Time from the start of the flight, seconds.
    pub t_s: f64,
    /// The camera pose relative to the static (CT) airway mesh, breathing included.
    pub world_from_camera: Pose,
    /// The branch the tip is in, as the planner knows it.
    pub branch: BranchId,
    /// True only during the contact phase of a scripted `contact` wall event.
    pub wall_contact: bool,
    /// Displacement of the anatomy at the tip caused by breathing at `t_s`, LPS millimetres
    /// (zero when breathing is off).
    pub breathing_offset_mm: Vec3,
}

/// A planned flight: a continuous trajectory over `[0, duration_s]`.
#[derive(Clone, Debug)]
pub struct Flight {
    fps: f64,
    duration_s: f64,
    frame_count: usize,
    knots: Vec<Knot>,
    legs: Vec<Leg>,
    curves: Curves,
    route: Vec<BranchId>,
    motion: Motion,
    noise: Noise,
    switches: Vec<Switch>,
    looks: Vec<Window>,
    walls: Vec<Wall>,
    /// Where each wall event moves the tip (one per `walls` entry).
    wall_targets: Vec<WallTarget>,
}

/// The timeline state at one step.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Knot {
    s_mm: f64,
    leg: u32,
}

/// A chain of branches from the flight's first branch down to a target.
#[derive(Clone, Debug)]
struct Leg {
    branches: Vec<BranchId>,
    /// Arc length at which each branch starts.
    start_s: Vec<f64>,
    length_mm: f64,
    /// Where an advance along this leg stops: a little short of the last branch's end.
    end_s: f64,
    /// Where the scope stops to look at each carina: `stops[j]` for the carina at the distal end
    /// of `branches[j]`.
    stops: Vec<f64>,
}

/// The motion parameters, converted to the planner's units.
#[derive(Clone, Copy, Debug)]
struct Motion {
    offset_fraction: f32,
    look_ahead_mm: f64,
    bend_max_rad: f32,
    roll_rad: f32,
    roll_wander_rad: f32,
    tremor_mm: f32,
    look_around_rad: f32,
    breathing_mm: f64,
    breathing_hz: f64,
}

/// A smooth bounded signal: a weighted sum of sines with seeded frequencies and phases,
/// |value| ≤ 1.
#[derive(Clone, Debug)]
struct Wander {
    /// `(weight, frequency_hz, phase_rad)`; weights sum to 1.
    terms: Vec<(f64, f64, f64)>,
}

impl Wander {
    fn new(seed: u64, label: &str, index: u64, lo_hz: f64, hi_hz: f64) -> Wander {
        let mut rng = seed::stream(seed, label, index);
        let mut terms: Vec<(f64, f64, f64)> = (0..3)
            .map(|_| {
                (
                    rng.random_range(0.5..1.0),
                    rng.random_range(lo_hz..=hi_hz),
                    rng.random_range(0.0..std::f64::consts::TAU),
                )
            })
            .collect();
        let total: f64 = terms.iter().map(|t| t.0).sum();
        for t in &mut terms {
            t.0 /= total;
        }
        Wander { terms }
    }

    fn at(&self, t_s: f64) -> f64 {
        self.terms
            .iter()
            .map(|(w, f, p)| w * (std::f64::consts::TAU * f * t_s + p).sin())
            .sum()
    }
}

/// Every seeded signal of a flight.
#[derive(Clone, Debug)]
struct Noise {
    speed: Wander,
    offset: [Wander; 2],
    roll: Wander,
    tremor: [Wander; 3],
}

impl Noise {
    fn new(seed: u64, tremor_hz: f64) -> Noise {
        let tremor = |i| Wander::new(seed, "flight.tremor", i, 0.8 * tremor_hz, 1.2 * tremor_hz);
        Noise {
            speed: Wander::new(seed, "flight.speed", 0, 0.1, 0.3),
            offset: [
                Wander::new(seed, "flight.offset", 0, 0.05, 0.2),
                Wander::new(seed, "flight.offset", 1, 0.05, 0.2),
            ],
            roll: Wander::new(seed, "flight.roll", 0, 0.02, 0.08),
            tremor: [tremor(0), tremor(1), tremor(2)],
        }
    }
}

/// A time window `[t0_s, t1_s]`.
#[derive(Clone, Copy, Debug)]
struct Window {
    t0_s: f64,
    t1_s: f64,
}

impl Window {
    /// Position in the window, 0..1, or `None` outside it.
    fn phase(&self, t_s: f64) -> Option<f64> {
        (t_s >= self.t0_s && t_s <= self.t1_s && self.t1_s > self.t0_s)
            .then(|| (t_s - self.t0_s) / (self.t1_s - self.t0_s))
    }
}

/// A dwell at a carina during which the view turns from one leg to another.
#[derive(Clone, Copy, Debug)]
struct Switch {
    window: Window,
    from_leg: u32,
    to_leg: u32,
}

/// A scripted wall event as placed on the timeline.
#[derive(Clone, Copy, Debug)]
struct Wall {
    window: Window,
    kind: WallEventKind,
    distance_mm: f32,
    side_rad: f32,
}

/// Where a wall event moves the tip: a world direction fixed when the event starts, and the
/// distance along it at each timeline step of the event.
#[derive(Clone, Debug)]
struct WallTarget {
    direction: Vec3,
    first_knot: usize,
    reach_mm: Vec<f32>,
}

impl WallTarget {
    /// The reach at `t`, interpolated between timeline steps.
    fn reach_at(&self, t: f64) -> f32 {
        let x = t * TIMELINE_HZ - self.first_knot as f64;
        if self.reach_mm.is_empty() || x < 0.0 {
            return 0.0;
        }
        let last = self.reach_mm.len() - 1;
        let i = (x.floor() as usize).min(last);
        let j = (i + 1).min(last);
        let f = (x - i as f64).clamp(0.0, 1.0) as f32;
        self.reach_mm[i] + (self.reach_mm[j] - self.reach_mm[i]) * f
    }
}

/// A step of the timeline's plan.
#[derive(Clone, Copy, Debug)]
enum Step {
    Advance { target_s: f64, speed: f64 },
    Retreat { target_s: f64, speed: f64 },
    Hold { duration_s: f64, kind: HoldKind },
}

#[derive(Clone, Copy, Debug)]
enum HoldKind {
    Pause,
    LookAround,
    Switch { to_leg: u32 },
    Wall { index: usize },
}

/// A scripted event, by kind and index in the spec.
#[derive(Clone, Copy, Debug)]
enum Event {
    Pause(usize),
    Withdrawal(usize),
    Wall(usize),
}

/// Smoothstep on 0..1.
fn smooth(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// Plans a flight through `airway` at `fps` frames per second; every random choice comes from
/// `seed`. Errors name the spec field at fault.
///
/// ```
/// use bronchosim::airway::Airway;
/// use bronchosim::anatomy::{AirwayTree, Branch, TreeParams};
/// use bronchosim::flight::{FlightKind, FlightSpec, plan};
/// use bronchosim::mesh::TriMesh;
/// use glam::Vec3;
///
/// let branch = |id, name: &str, parent, children, generation, points_mm: Vec<Vec3>| Branch {
///     id,
///     name: Some(name.to_owned()),
///     parent,
///     children,
///     generation,
///     horsfield_order: 2 - generation,
///     lobe: None,
///     radii_mm: vec![8.0 - 2.0 * generation as f32; points_mm.len()],
///     points_mm,
/// };
/// let tree = AirwayTree {
///     seed: 1,
///     params: TreeParams::adult(),
///     branches: vec![
///         branch(0, "Trachea", None, vec![1], 0, vec![Vec3::new(0.0, 0.0, 100.0), Vec3::ZERO]),
///         branch(1, "RMB", Some(0), vec![], 1, vec![Vec3::ZERO, Vec3::new(-15.0, 0.0, -20.0)]),
///     ],
/// };
/// // A centerline-only airway (no mesh): the planner takes each lumen as a tube.
/// let airway = Airway::new(tree, TriMesh::default())?;
/// let mut spec = FlightSpec::new(FlightKind::Route);
/// spec.route = vec!["Trachea".to_owned(), "RMB".to_owned()];
/// spec.start_mm = 80.0;
/// let flight = plan(&airway, &spec, 15.0, 7)?;
/// let last = flight.sample(flight.duration_s());
/// assert_eq!(last.branch, 1);
/// assert_eq!(flight.route_branches(), &[0, 1]);
/// assert_eq!(flight.frame_count(), (flight.duration_s() * 15.0).ceil() as usize);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn plan(
    airway: &Airway,
    spec: &FlightSpec,
    fps: f64,
    seed: u64,
) -> Result<Flight, FlightError> {
    spec.validate()?;
    if !(fps.is_finite() && fps > 0.0 && fps <= MAX_FPS) {
        return Err(FlightError::Invalid {
            field: "fps".to_owned(),
            value: fps.to_string(),
            allowed: format!("above 0, up to {MAX_FPS}"),
        });
    }
    let fixed = spec.fixed_duration_s(fps);
    if let Some(d) = fixed {
        spec.check_events_within(d)?;
    }
    let mut planner = Planner::new(airway, spec, seed);
    let (targets, first) = planner.targets()?;
    for t in &targets {
        planner.add_leg(t.clone());
    }
    let first_length = planner.curves.get(first).length_mm;
    if spec.start_mm >= first_length {
        return Err(FlightError::Invalid {
            field: "start_mm".to_owned(),
            value: spec.start_mm.to_string(),
            allowed: format!(
                "less than the length of the first branch ({first_length:.1} mm in this airway)"
            ),
        });
    }
    let queue = planner.initial_plan();
    let duration_s = planner.run(queue, fixed)?;
    let frame_count = ((duration_s * fps - 1e-9).ceil().max(1.0)) as usize;
    let mut flight = Flight {
        fps,
        duration_s,
        frame_count,
        knots: planner.knots,
        legs: planner.legs,
        curves: planner.curves,
        route: Vec::new(),
        motion: planner.motion,
        noise: planner.noise,
        switches: planner.switches,
        looks: planner.looks,
        walls: planner.walls,
        wall_targets: Vec::new(),
    };
    flight.route = flight.flown_branches();
    flight.wall_targets = flight.place_walls(airway);
    Ok(flight)
}

/// The planner's working state.
struct Planner<'a> {
    airway: &'a Airway,
    spec: &'a FlightSpec,
    curves: Curves,
    legs: Vec<Leg>,
    knots: Vec<Knot>,
    motion: Motion,
    noise: Noise,
    switches: Vec<Switch>,
    looks: Vec<Window>,
    walls: Vec<Wall>,
    seed: u64,
}

impl<'a> Planner<'a> {
    fn new(airway: &'a Airway, spec: &'a FlightSpec, seed: u64) -> Planner<'a> {
        Planner {
            airway,
            spec,
            curves: Curves::default(),
            legs: Vec::new(),
            knots: Vec::new(),
            motion: Motion {
                offset_fraction: spec.centerline_offset_fraction as f32,
                look_ahead_mm: spec.look_ahead_mm,
                bend_max_rad: (spec.tip_bend_max_deg as f32).to_radians(),
                roll_rad: (spec.roll_deg as f32).to_radians(),
                roll_wander_rad: (spec.roll_wander_deg as f32).to_radians(),
                tremor_mm: spec.tremor_amplitude_mm as f32,
                look_around_rad: (spec.look_around_deg as f32).to_radians(),
                breathing_mm: spec.breathing.amplitude_mm,
                breathing_hz: spec.breathing.rate_per_min / 60.0,
            },
            noise: Noise::new(seed, spec.tremor_frequency_hz),
            switches: Vec::new(),
            looks: Vec::new(),
            walls: Vec::new(),
            seed,
        }
    }

    /// The id of branch `name`, or an error naming `field`.
    fn branch_id(&self, name: &str, field: &str) -> Result<BranchId, FlightError> {
        self.airway
            .tree()
            .branch_by_name(name)
            .map(|b| b.id)
            .ok_or_else(|| FlightError::UnknownBranch {
                field: field.to_owned(),
                name: name.to_owned(),
            })
    }

    /// The branches from `from` (exclusive) down through each of `names` in turn, unnamed
    /// intermediates included; `from = None` starts at `names[0]`.
    fn chain(
        &self,
        from: Option<BranchId>,
        names: &[String],
        field: &str,
    ) -> Result<Vec<BranchId>, FlightError> {
        let tree = self.airway.tree();
        let mut out = Vec::new();
        let mut prev = from;
        for (k, name) in names.iter().enumerate() {
            let at = format!("{field}[{k}]");
            let id = self.branch_id(name, &at)?;
            match prev {
                None => out.push(id),
                Some(p) => {
                    let path = tree.path_from_root(id);
                    let Some(pos) = path.iter().position(|&b| b == p) else {
                        return Err(FlightError::NotBelow {
                            field: at,
                            name: name.clone(),
                            previous: branch_label(self.airway, p),
                        });
                    };
                    if pos + 1 == path.len() {
                        return Err(FlightError::NotBelow {
                            field: at,
                            name: name.clone(),
                            previous: branch_label(self.airway, p),
                        });
                    }
                    out.extend_from_slice(&path[pos + 1..]);
                }
            }
            prev = Some(id);
        }
        Ok(out)
    }

    /// The legs to fly (as branch chains) and the first branch.
    fn targets(&self) -> Result<(Vec<Vec<BranchId>>, BranchId), FlightError> {
        match self.spec.kind {
            FlightKind::Route => {
                let chain = self.chain(None, &self.spec.route, "route")?;
                let first = chain[0];
                Ok((vec![chain], first))
            }
            FlightKind::Survey => {
                let tree = self.airway.tree();
                let root = tree
                    .root()
                    .map(|b| b.id)
                    .ok_or_else(|| FlightError::Invalid {
                        field: "kind".to_owned(),
                        value: "\"survey\"".to_owned(),
                        allowed: "an airway with a trachea".to_owned(),
                    })?;
                let mut legs = Vec::new();
                for (i, lobe) in self.spec.survey_lobes().into_iter().enumerate() {
                    let targets = survey_targets(self.airway, lobe, self.spec.survey_depth());
                    if targets.is_empty() {
                        return Err(FlightError::UnknownBranch {
                            field: format!("survey_lobes[{i}]"),
                            name: lobe.as_str().to_owned(),
                        });
                    }
                    legs.extend(targets.into_iter().map(|t| tree.path_from_root(t)));
                }
                Ok((legs, root))
            }
        }
    }

    /// Adds a leg along `branches` and returns its index.
    fn add_leg(&mut self, branches: Vec<BranchId>) -> u32 {
        for &b in &branches {
            self.curves.ensure(self.airway, b);
        }
        let mut start_s = Vec::with_capacity(branches.len());
        let mut stops = Vec::with_capacity(branches.len());
        let mut s = 0.0;
        let margin = self.motion.breathing_mm + 0.5;
        for &b in &branches {
            let c = self.curves.get(b);
            start_s.push(s);
            s += c.length_mm;
            // Stop a few radii short of the carina, where the carina fills the view; never
            // so close that breathing carries the tip past the branch point.
            let r = f64::from(c.radii_mm.last().copied().unwrap_or(1.0));
            let back = (2.5 * r).clamp(4.0, 12.0).max(margin);
            stops.push((s - back).max(0.0));
        }
        let last = self.curves.get(*branches.last().unwrap_or(&0));
        let r_end = f64::from(last.radii_mm.last().copied().unwrap_or(1.0));
        let end_margin = (1.5 * r_end).clamp(1.5, 8.0).min(0.5 * last.length_mm);
        let leg = Leg {
            end_s: (s - end_margin).max(0.0),
            length_mm: s,
            start_s,
            stops,
            branches,
        };
        self.legs.push(leg);
        (self.legs.len() - 1) as u32
    }

    /// The plan before any scripted event: along the route, or through every survey target.
    fn initial_plan(&self) -> VecDeque<Step> {
        let speed = self.spec.insertion_speed_mm_per_s;
        let mut queue = VecDeque::new();
        for (i, leg) in self.legs.iter().enumerate() {
            queue.push_back(Step::Advance {
                target_s: leg.end_s,
                speed,
            });
            let back_to = match self.legs.get(i + 1) {
                Some(next) => {
                    let shared = common_prefix(&leg.branches, &next.branches);
                    leg.stops[shared.max(1) - 1]
                }
                // The end of a survey: back to the main carina, where it began.
                None if self.spec.kind == FlightKind::Survey => leg.stops[0],
                None => continue,
            };
            queue.push_back(Step::Retreat {
                target_s: back_to,
                speed: super::spec::defaults::withdrawal_speed_mm_per_s(),
            });
            if i + 1 < self.legs.len() {
                queue.push_back(Step::Hold {
                    duration_s: SWITCH_DWELL_S,
                    kind: HoldKind::Switch {
                        to_leg: (i + 1) as u32,
                    },
                });
            }
        }
        queue
    }

    /// The scripted events in the order they start.
    fn events(&self) -> Vec<(f64, Event)> {
        let mut events: Vec<(f64, Event)> = Vec::new();
        events.extend(
            self.spec
                .pauses
                .iter()
                .enumerate()
                .map(|(i, p)| (p.start_s, Event::Pause(i))),
        );
        events.extend(
            self.spec
                .withdrawals
                .iter()
                .enumerate()
                .map(|(i, w)| (w.start_s, Event::Withdrawal(i))),
        );
        events.extend(
            self.spec
                .wall_events
                .iter()
                .enumerate()
                .map(|(i, w)| (w.start_s, Event::Wall(i))),
        );
        events.sort_by(|a, b| a.0.total_cmp(&b.0));
        events
    }

    /// Steps the timeline until the fixed duration, or until the plan and every scripted event
    /// are done; returns the duration.
    fn run(&mut self, mut queue: VecDeque<Step>, fixed: Option<f64>) -> Result<f64, FlightError> {
        let dt = 1.0 / TIMELINE_HZ;
        let events = self.events();
        let mut next_event = 0;
        let mut leg = 0u32;
        let mut s = self.spec.start_mm;
        let mut v = 0.0f64;
        // The step in progress, with its end time when it is a hold.
        let mut current: Option<(Step, f64)> = None;
        self.knots.push(Knot { s_mm: s, leg });
        let mut idx = 0usize;
        loop {
            let t = idx as f64 * dt;
            while next_event < events.len() && events[next_event].0 <= t + 1e-9 {
                let (_, event) = events[next_event];
                next_event += 1;
                match event {
                    Event::Pause(i) => {
                        let hold = Step::Hold {
                            duration_s: self.spec.pauses[i].duration_s,
                            kind: HoldKind::Pause,
                        };
                        interrupt(&mut queue, &mut current, hold);
                    }
                    Event::Wall(i) => {
                        let hold = Step::Hold {
                            duration_s: self.spec.wall_events[i].duration_s,
                            kind: HoldKind::Wall { index: i },
                        };
                        interrupt(&mut queue, &mut current, hold);
                    }
                    Event::Withdrawal(i) => {
                        let steps = self.withdrawal(i, leg, s, t)?;
                        queue = steps;
                        current = None;
                    }
                }
            }
            if current.is_none()
                && let Some(step) = queue.pop_front()
            {
                current = Some(self.start(step, t, &mut leg, &mut v));
            }
            let mut finished = false;
            match current {
                Some((Step::Advance { target_s, speed }, _)) => {
                    let (s_new, v_new, done) = self.travel(s, v, target_s, speed, t);
                    let trigger = (self.spec.look_around_s > 0.0)
                        .then(|| {
                            self.legs[leg as usize]
                                .stops
                                .iter()
                                .copied()
                                .find(|&stop| s < stop && stop <= s_new && stop < target_s)
                        })
                        .flatten();
                    if let Some(stop) = trigger {
                        s = stop;
                        v = 0.0;
                        queue.push_front(Step::Advance { target_s, speed });
                        queue.push_front(Step::Hold {
                            duration_s: self.spec.look_around_s,
                            kind: HoldKind::LookAround,
                        });
                        finished = true;
                    } else {
                        s = s_new;
                        v = v_new;
                        finished = done;
                    }
                }
                Some((Step::Retreat { target_s, speed }, _)) => {
                    let (s_new, v_new, done) = self.travel(s, v, target_s, speed, t);
                    s = s_new;
                    v = v_new;
                    finished = done;
                }
                Some((Step::Hold { .. }, end_s)) => finished = t + dt >= end_s - 1e-9,
                None => {}
            }
            if finished {
                current = None;
            }
            idx += 1;
            self.knots.push(Knot { s_mm: s, leg });
            let t_next = idx as f64 * dt;
            match fixed {
                Some(d) if t_next >= d => return Ok(d),
                Some(_) => {}
                None => {
                    if current.is_none() && queue.is_empty() && next_event == events.len() {
                        return Ok(t_next);
                    }
                }
            }
            if t_next > MAX_DURATION_S {
                return Err(FlightError::Invalid {
                    field: "duration_s".to_owned(),
                    value: "(until the route is done)".to_owned(),
                    allowed: format!(
                        "a flight of at most {MAX_DURATION_S} s: set duration_s or lower the \
                         number of targets"
                    ),
                });
            }
        }
    }

    /// Starts `step` at `t`: holds get their end time and their overlay, a leg switch changes
    /// the leg, moves start from rest.
    fn start(&mut self, step: Step, t: f64, leg: &mut u32, v: &mut f64) -> (Step, f64) {
        *v = 0.0;
        let Step::Hold { duration_s, kind } = step else {
            return (step, f64::INFINITY);
        };
        let window = Window {
            t0_s: t,
            t1_s: t + duration_s,
        };
        match kind {
            HoldKind::Pause => {}
            HoldKind::LookAround => self.looks.push(window),
            HoldKind::Switch { to_leg } => {
                self.switches.push(Switch {
                    window,
                    from_leg: *leg,
                    to_leg,
                });
                *leg = to_leg;
            }
            HoldKind::Wall { index } => {
                let e = &self.spec.wall_events[index];
                let side_rad = match e.side_deg {
                    Some(d) => (d as f32).to_radians(),
                    None => seed::stream(self.seed, "flight.wall", index as u64)
                        .random_range(0.0..std::f32::consts::TAU),
                };
                self.walls.push(Wall {
                    window,
                    kind: e.kind,
                    distance_mm: e
                        .distance_mm
                        .unwrap_or_else(super::spec::defaults::approach_distance_mm)
                        as f32,
                    side_rad,
                });
            }
        }
        (step, t + duration_s)
    }

    /// One timeline step of a move from `s` towards `target_s` at up to `speed` (mm/s):
    /// accelerates from rest, varies the cruising speed smoothly, and slows down before the
    /// target. Returns the new `s`, the new speed and whether the target is reached.
    fn travel(&self, s: f64, v: f64, target_s: f64, speed: f64, t: f64) -> (f64, f64, bool) {
        let dt = 1.0 / TIMELINE_HZ;
        let remaining = (target_s - s).abs();
        let accel = speed / ACCEL_TIME_S;
        let cruise = speed * (1.0 + self.spec.speed_variation * self.noise.speed.at(t)).max(0.2);
        let v_new = cruise
            .min(v + accel * dt)
            .min((2.0 * accel * remaining).sqrt())
            .max(0.05 * speed);
        let step = v_new * dt;
        if step >= remaining {
            (target_s, 0.0, true)
        } else {
            (s + step * (target_s - s).signum(), v_new, false)
        }
    }

    /// The steps of withdrawal `i`, starting at `t` with the tip at `s` on `leg`.
    fn withdrawal(
        &mut self,
        i: usize,
        leg: u32,
        s: f64,
        t: f64,
    ) -> Result<VecDeque<Step>, FlightError> {
        let w = &self.spec.withdrawals[i];
        let field = format!("withdrawals[{i}].to");
        let to = self.branch_id(&w.to, &field)?;
        let current = &self.legs[leg as usize];
        let Some(j) = current.branches.iter().position(|&b| b == to) else {
            return Err(FlightError::NotPassed {
                field,
                name: w.to.clone(),
                reason: format!(
                    "it is not on the path the scope has flown by t = {t:.2} s ({})",
                    current
                        .branches
                        .iter()
                        .map(|&b| branch_label(self.airway, b))
                        .collect::<Vec<_>>()
                        .join(" -> ")
                ),
            });
        };
        let stop = current.stops[j];
        if s < stop - 1e-6 {
            return Err(FlightError::NotPassed {
                field,
                name: w.to.clone(),
                reason: format!(
                    "at t = {t:.2} s the tip is {s:.1} mm along the path, before that branch's \
                     distal carina ({stop:.1} mm); start the withdrawal later or withdraw to a \
                     branch nearer the start"
                ),
            });
        }
        let next = if w.then.is_empty() {
            leg
        } else {
            let mut branches = current.branches[..=j].to_vec();
            let tail = self.chain(Some(to), &w.then, &format!("withdrawals[{i}].then"))?;
            branches.extend(tail);
            self.add_leg(branches)
        };
        let mut steps = VecDeque::new();
        steps.push_back(Step::Retreat {
            target_s: stop,
            speed: w.speed_mm_per_s,
        });
        steps.push_back(Step::Hold {
            duration_s: SWITCH_DWELL_S,
            kind: HoldKind::Switch { to_leg: next },
        });
        steps.push_back(Step::Advance {
            target_s: self.legs[next as usize].end_s,
            speed: self.spec.insertion_speed_mm_per_s,
        });
        Ok(steps)
    }
}

/// Puts `hold` in front of the plan: a move in progress resumes after it; a hold in progress
/// finishes first.
fn interrupt(queue: &mut VecDeque<Step>, current: &mut Option<(Step, f64)>, hold: Step) {
    match current.take() {
        Some((Step::Hold { .. }, end)) => {
            queue.push_front(hold);
            *current = Some((
                Step::Hold {
                    duration_s: 0.0,
                    kind: HoldKind::Pause,
                },
                end,
            ));
        }
        Some((step, _)) => {
            queue.push_front(step);
            queue.push_front(hold);
        }
        None => queue.push_front(hold),
    }
}

/// How many leading branches two chains share.
fn common_prefix(a: &[BranchId], b: &[BranchId]) -> usize {
    a.iter().zip(b).take_while(|(x, y)| x == y).count()
}

/// A branch's name, or `branch <id>` for an unnamed one.
fn branch_label(airway: &Airway, id: BranchId) -> String {
    airway
        .tree()
        .branch(id)
        .and_then(|b| b.name.clone())
        .unwrap_or_else(|| format!("branch {id}"))
}

/// The branches a survey visits in `lobe`: the lobar bronchus, or its segmental bronchi in
/// Boyden order.
fn survey_targets(airway: &Airway, lobe: Lobe, depth: SurveyDepth) -> Vec<BranchId> {
    let tree = airway.tree();
    let lobar = match lobe {
        Lobe::RUL => "RUL",
        Lobe::RML => "RML",
        Lobe::RLL => "RLL",
        Lobe::LUL => "LUL",
        Lobe::LLL => "LLL",
    };
    let lobar_id = tree.branch_by_name(lobar).map(|b| b.id);
    if depth == SurveyDepth::Segmental {
        let segments: Vec<BranchId> = CENTRAL_NAMES
            .iter()
            .filter(|n| n.starts_with("RB") || n.starts_with("LB"))
            .filter_map(|n| tree.branch_by_name(n))
            .filter(|b| b.lobe == Some(lobe))
            .map(|b| b.id)
            .collect();
        if !segments.is_empty() {
            return segments;
        }
    }
    lobar_id.into_iter().collect()
}

/// What a leg gives at one arc length.
#[derive(Clone, Copy, Debug)]
struct LegFrame {
    curve: CurvePoint,
    /// Direction of the scope's shaft behind the tip: from the curve point [`SHAFT_MM`] back
    /// to the tip's. It turns more slowly than the curve tangent at a sharp carina, as the
    /// real shaft does, and is what the tip bends from.
    shaft: Vec3,
    look_mm: Vec3,
    branch: BranchId,
}

impl Flight {
    /// Length of the flight, seconds.
    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }

    /// The frame rate the flight was planned for, frames per second.
    pub fn fps(&self) -> f64 {
        self.fps
    }

    /// Number of frames at [`Flight::fps`] covering the duration (frames at `i / fps`, the
    /// last one before the end).
    pub fn frame_count(&self) -> usize {
        self.frame_count
    }

    /// Time of frame `index`, seconds (`index / fps`).
    pub fn frame_time_s(&self, index: usize) -> f64 {
        index as f64 / self.fps
    }

    /// The branches the tip actually passes through, in order, with re-visits after
    /// withdrawals (an unnamed trunk between two named branches included).
    pub fn route_branches(&self) -> &[BranchId] {
        &self.route
    }

    /// The pose and state at `t_s` seconds, continuous in `t_s` (for sub-frame motion blur);
    /// `t_s` is clamped to `[0, duration]` (NaN reads as 0).
    pub fn sample(&self, t_s: f64) -> FlightSample {
        self.sample_inner(t_s, true)
    }

    /// Leg and arc length at `t` (clamped), interpolated between timeline steps.
    fn knot_at(&self, t: f64) -> (u32, f64) {
        let x = t * TIMELINE_HZ;
        let last = self.knots.len() - 1;
        let i = (x.floor() as usize).min(last);
        let j = (i + 1).min(last);
        let f = (x - i as f64).clamp(0.0, 1.0);
        let (a, b) = (self.knots[i], self.knots[j]);
        let leg = if f < 0.5 { a.leg } else { b.leg };
        (leg, a.s_mm + (b.s_mm - a.s_mm) * f)
    }

    /// The curve, look-at point and branch at arc length `s` along `leg` (clamped).
    fn leg_frame(&self, leg: u32, s: f64) -> LegFrame {
        let l = &self.legs[leg as usize];
        let s = s.clamp(0.0, l.length_mm);
        let j = l.start_s.partition_point(|&x| x <= s).max(1) - 1;
        let branch = l.branches[j];
        let curve = self.curves.get(branch).at(s - l.start_s[j]);
        let ahead = s + self.motion.look_ahead_mm;
        let look_mm = if ahead <= l.length_mm {
            let k = l.start_s.partition_point(|&x| x <= ahead).max(1) - 1;
            self.curves
                .get(l.branches[k])
                .at(ahead - l.start_s[k])
                .point_mm
        } else {
            let end = self.curves.get(branch_last(l)).at(f64::INFINITY);
            end.point_mm + end.tangent * (ahead - l.length_mm) as f32
        };
        let back = s - SHAFT_MM;
        let behind = if back >= 0.0 {
            let k = l.start_s.partition_point(|&x| x <= back).max(1) - 1;
            self.curves
                .get(l.branches[k])
                .at(back - l.start_s[k])
                .point_mm
        } else {
            let first = self.curves.get(l.branches[0]).at(0.0);
            first.point_mm + first.tangent * back as f32
        };
        LegFrame {
            shaft: (curve.point_mm - behind)
                .try_normalize()
                .unwrap_or(curve.tangent),
            curve,
            look_mm,
            branch,
        }
    }

    /// Anatomy shift along the centerline from breathing at `t`, millimetres.
    fn breathing_shift_mm(&self, t: f64) -> f64 {
        if self.motion.breathing_mm <= 0.0 {
            return 0.0;
        }
        self.motion.breathing_mm * (std::f64::consts::TAU * self.motion.breathing_hz * t).sin()
    }

    /// The leg frame at `t` (breathing and leg switches applied) and the breathing offset.
    fn frame_at(&self, t: f64) -> (LegFrame, Vec3) {
        let (leg, s) = self.knot_at(t);
        let s_eff = s - self.breathing_shift_mm(t);
        let mut frame = self.leg_frame(leg, s_eff);
        let breathing_offset_mm = if self.motion.breathing_mm > 0.0 {
            self.leg_frame(leg, s).curve.point_mm - frame.curve.point_mm
        } else {
            Vec3::ZERO
        };
        if let Some(sw) = self
            .switches
            .iter()
            .find(|sw| sw.window.phase(t).is_some() && sw.from_leg != sw.to_leg)
        {
            let w = smooth(sw.window.phase(t).unwrap_or(0.0)) as f32;
            let from = self.leg_frame(sw.from_leg, s_eff);
            let to = self.leg_frame(sw.to_leg, s_eff);
            frame = LegFrame {
                curve: CurvePoint {
                    point_mm: from.curve.point_mm.lerp(to.curve.point_mm, w),
                    tangent: from
                        .curve
                        .tangent
                        .lerp(to.curve.tangent, w)
                        .try_normalize()
                        .unwrap_or(to.curve.tangent),
                    normal: from
                        .curve
                        .normal
                        .lerp(to.curve.normal, w)
                        .try_normalize()
                        .unwrap_or(to.curve.normal),
                    radius_mm: from.curve.radius_mm.min(to.curve.radius_mm),
                    clearance_mm: from.curve.clearance_mm.min(to.curve.clearance_mm),
                },
                look_mm: from.look_mm.lerp(to.look_mm, w),
                shaft: from
                    .shaft
                    .lerp(to.shaft, w)
                    .try_normalize()
                    .unwrap_or(to.shaft),
                branch: if w < 0.5 { from.branch } else { to.branch },
            };
        }
        (frame, breathing_offset_mm)
    }

    fn sample_inner(&self, t_s: f64, with_walls: bool) -> FlightSample {
        let t = if t_s.is_nan() {
            0.0
        } else {
            t_s.clamp(0.0, self.duration_s)
        };
        let (frame, breathing_offset_mm) = self.frame_at(t);
        let c = frame.curve;
        let m = &self.motion;
        let shaft = frame.shaft;
        // Lateral offset and tremor share the room the wall leaves beyond the margin, so the
        // lens stays at least WALL_MARGIN_MM from the wall.
        let budget = (c.clearance_mm - WALL_MARGIN_MM).max(0.0);
        let tremor_mm = m.tremor_mm.min(budget);
        let offset_max = (m.offset_fraction * c.radius_mm)
            .min(budget - tremor_mm)
            .max(0.0);
        let mut o = glam::DVec2::new(self.noise.offset[0].at(t), self.noise.offset[1].at(t));
        if o.length() > 1.0 {
            o /= o.length();
        }
        let binormal = c.tangent.cross(c.normal);
        let lateral = (c.normal * o.x as f32 + binormal * o.y as f32) * offset_max;
        let tremor = Vec3::new(
            self.noise.tremor[0].at(t) as f32,
            self.noise.tremor[1].at(t) as f32,
            self.noise.tremor[2].at(t) as f32,
        ) * (tremor_mm / 3.0f32.sqrt());
        let wall = if with_walls { self.wall_at(t) } else { None };
        let (w, wall_push, contact_dir, wall_contact) = match wall {
            Some((i, weight, contact)) => {
                let e = &self.walls[i];
                let dir = self.wall_targets[i].direction;
                let k = self.wall_targets[i].reach_at(t);
                let tilt = (e.kind == WallEventKind::Contact).then_some(dir);
                (weight as f32, dir * k, tilt, contact)
            }
            None => (0.0, Vec3::ZERO, None, false),
        };
        let eye = c.point_mm + (lateral + tremor) * (1.0 - w) + wall_push * w;

        // Orientation: aim at the look-ahead point within the tip's bend, roll, look around.
        let t_axis = shaft;
        let look = (frame.look_mm - eye).try_normalize().unwrap_or(t_axis);
        let (axis, angle) = Quat::from_rotation_arc(t_axis, look).to_axis_angle();
        let bend = Quat::from_axis_angle(axis, angle.min(m.bend_max_rad).min(3.0));

        let down = (c.normal - t_axis * c.normal.dot(t_axis))
            .try_normalize()
            .unwrap_or(c.normal);
        let base = Quat::from_mat3(&Mat3::from_cols(down.cross(t_axis), down, t_axis));
        let roll = m.roll_rad + m.roll_wander_rad * self.noise.roll.at(t) as f32;
        let swing = self
            .looks
            .iter()
            .find_map(|l| l.phase(t))
            .map(|u| {
                let a = std::f64::consts::TAU * u;
                // One swing each way that starts and ends at rest; 0.6495 is the peak of
                // sin(a)·(1 − cos a)/2.
                (a.sin() * (1.0 - a.cos()) * 0.5 / 0.649_519) as f32 * m.look_around_rad
            })
            .unwrap_or(0.0);
        let mut rotation = bend * base * Quat::from_rotation_z(roll) * Quat::from_rotation_x(swing);
        if let Some(dir) = contact_dir {
            let forward = rotation * Vec3::Z;
            if let Some(axis) = forward.cross(dir).try_normalize() {
                let tilt = CONTACT_TILT_RAD.min(m.bend_max_rad) * w;
                rotation = Quat::from_axis_angle(axis, tilt) * rotation;
            }
        }
        FlightSample {
            t_s: t,
            world_from_camera: Pose::new(rotation, eye),
            branch: frame.branch,
            wall_contact,
            breathing_offset_mm,
        }
    }

    /// The wall event active at `t`: its index, how far the tip has moved to the wall (0..1)
    /// and whether it is in the contact phase of a contact.
    fn wall_at(&self, t: f64) -> Option<(usize, f64, bool)> {
        if self.wall_targets.len() != self.walls.len() {
            return None;
        }
        self.walls.iter().enumerate().find_map(|(i, e)| {
            let u = e.window.phase(t)?;
            let weight = if u < WALL_IN {
                smooth(u / WALL_IN)
            } else if u <= WALL_OUT {
                1.0
            } else {
                smooth((1.0 - u) / (1.0 - WALL_OUT))
            };
            let contact = e.kind == WallEventKind::Contact && (WALL_IN..=WALL_OUT).contains(&u);
            Some((i, weight, contact))
        })
    }

    /// The branches the timeline passes through, consecutive repeats merged.
    fn flown_branches(&self) -> Vec<BranchId> {
        let mut out: Vec<BranchId> = Vec::new();
        for k in &self.knots {
            let l = &self.legs[k.leg as usize];
            let s = k.s_mm.clamp(0.0, l.length_mm);
            let j = l.start_s.partition_point(|&x| x <= s).max(1) - 1;
            let b = l.branches[j];
            if out.last() != Some(&b) {
                out.push(b);
            }
        }
        out
    }

    /// The world direction of each wall event and how far the tip moves along it at every
    /// timeline step of the event, measured on the airway's wall now so that sampling needs no
    /// mesh.
    fn place_walls(&self, airway: &Airway) -> Vec<WallTarget> {
        let mut out = Vec::with_capacity(self.walls.len());
        for e in &self.walls {
            let t0 = e.window.t0_s;
            let pose = self.sample_inner(t0, false).world_from_camera;
            let (frame, _) = self.frame_at(t0);
            let t_axis = frame.curve.tangent;
            // Clockwise from image up (−v): up is camera −y, right is camera +x.
            let in_camera = Vec3::new(e.side_rad.sin(), -e.side_rad.cos(), 0.0);
            let world = pose.transform_vector(in_camera);
            let direction = (world - t_axis * world.dot(t_axis))
                .try_normalize()
                .unwrap_or(frame.curve.normal);
            let first_knot = (t0 * TIMELINE_HZ).floor() as usize;
            let last_knot = ((e.window.t1_s * TIMELINE_HZ).ceil() as usize) + 1;
            let reach_mm = (first_knot..=last_knot)
                .map(|k| {
                    let (f, _) = self.frame_at(k as f64 / TIMELINE_HZ);
                    wall_reach_mm(airway, f.curve.point_mm, direction, e, f.curve.radius_mm)
                })
                .collect();
            out.push(WallTarget {
                direction,
                first_knot,
                reach_mm,
            });
        }
        out
    }
}

/// How far from the curve point `from` the tip moves along `dir` for wall event `e`: to the
/// wall itself for a contact, to `distance_mm` from it for an approach. An airway without a
/// mesh is taken as a tube of radius `radius_mm`.
fn wall_reach_mm(airway: &Airway, from: Vec3, dir: Vec3, e: &Wall, radius_mm: f32) -> f32 {
    let Some(bvh) = airway.wall_bvh() else {
        return match e.kind {
            WallEventKind::Contact => radius_mm,
            WallEventKind::Approach => (radius_mm - e.distance_mm).max(0.0),
        };
    };
    let Some(hit) = bvh.intersect(from, dir, 4.0 * radius_mm + 20.0) else {
        return 0.0;
    };
    match e.kind {
        WallEventKind::Contact => hit.t_mm,
        WallEventKind::Approach => {
            let dist = |k: f32| airway.distance_to_wall_mm(from + dir * k).unwrap_or(0.0);
            if dist(0.0) <= e.distance_mm {
                return 0.0;
            }
            let (mut lo, mut hi) = (0.0f32, hit.t_mm);
            for _ in 0..24 {
                let mid = 0.5 * (lo + hi);
                if dist(mid) > e.distance_mm {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            lo
        }
    }
}

/// The last branch of a leg.
fn branch_last(leg: &Leg) -> BranchId {
    leg.branches.last().copied().unwrap_or(0)
}
