//! Planner tests on a grown adult airway meshed coarsely (built once per test binary), and on
//! centerline-only airways for the bundled scenario library.

use std::sync::OnceLock;

use glam::Vec3;

use super::*;
use crate::airway::Airway;
use crate::anatomy::{BranchId, Lobe, TreeParams, grow};
use crate::mesh::{MeshParams, TriMesh, build};

/// `grow(adult, seed 7)` meshed at 0.9 mm.
fn airway() -> &'static Airway {
    static AIRWAY: OnceLock<Airway> = OnceLock::new();
    AIRWAY.get_or_init(|| {
        let tree = grow(&TreeParams::adult(), 7).expect("the adult preset grows");
        let params = MeshParams {
            voxel_mm: 0.9,
            ..MeshParams::default()
        };
        let mesh = build(&tree, &params).expect("the grown tree meshes");
        Airway::new(tree, mesh).expect("a valid airway")
    })
}

fn route(names: &[&str]) -> FlightSpec {
    let mut f = FlightSpec::new(FlightKind::Route);
    f.route = names.iter().map(|s| (*s).to_owned()).collect();
    f
}

fn id(name: &str) -> BranchId {
    airway()
        .tree()
        .branch_by_name(name)
        .unwrap_or_else(|| panic!("the test airway has {name}"))
        .id
}

fn frames(f: &Flight) -> Vec<FlightSample> {
    (0..f.frame_count())
        .map(|i| f.sample(f.frame_time_s(i)))
        .collect()
}

/// The branch sequence `branch_at` sees along the frames, consecutive repeats merged; `None`
/// (outside every lumen) is kept so that a test can fail on it.
fn located(samples: &[FlightSample]) -> Vec<Option<BranchId>> {
    let mut out = Vec::new();
    for s in samples {
        let b = airway().branch_at(s.world_from_camera.translation_mm);
        if out.last() != Some(&b) {
            out.push(b);
        }
    }
    out
}

/// Whether `names` occur in `seq` in order (other entries may come between).
fn in_order(seq: &[Option<BranchId>], names: &[&str]) -> bool {
    let mut it = seq.iter();
    names.iter().all(|n| {
        let want = Some(id(n));
        it.any(|b| *b == want)
    })
}

/// Every frame not in a scripted contact is inside the lumen, with the planner's margin
/// outside wall events.
fn assert_inside(f: &Flight, samples: &[FlightSample], spec: &FlightSpec) {
    let a = airway();
    let in_wall_event = |t: f64| {
        spec.wall_events
            .iter()
            .any(|e| t >= e.start_s - 0.1 && t <= e.start_s + e.duration_s + 1.0)
    };
    for (i, s) in samples.iter().enumerate() {
        if s.wall_contact {
            continue;
        }
        let p = s.world_from_camera.translation_mm;
        let d = a.signed_distance_to_wall_mm(p).expect("a meshed airway");
        assert!(
            d > 0.0,
            "frame {i} (t = {:.2} s) is outside the lumen: {d} mm",
            f.frame_time_s(i)
        );
        if !in_wall_event(s.t_s) {
            // The margin is kept against the wall distance of the curve vertices, which the
            // ray-parity `inside` and the closest-point query agree on to rounding.
            assert!(
                d >= 0.99 * WALL_MARGIN_MM,
                "frame {i} (t = {:.2} s) is {d} mm from the wall",
                f.frame_time_s(i)
            );
        }
    }
}

#[test]
fn routes_stay_inside_and_follow_the_names_in_order() {
    for (names, bend_deg) in [
        (&["Trachea", "RMB", "RIB", "RLL", "RB9"][..], 60.0),
        (&["Trachea", "LMB", "LLL", "LB9"][..], 60.0),
        (&["Trachea", "RMB", "RUL", "RB1"][..], 90.0),
        (&["Trachea", "LMB", "LUL", "LUL-UD", "LB3"][..], 60.0),
    ] {
        let mut spec = route(names);
        spec.start_mm = 70.0;
        spec.insertion_speed_mm_per_s = 8.0;
        spec.tip_bend_max_deg = bend_deg;
        let f = plan(airway(), &spec, 15.0, 3).expect("plans");
        let samples = frames(&f);
        assert_inside(&f, &samples, &spec);
        let seq = located(&samples);
        assert!(
            !seq.contains(&None),
            "{names:?}: a frame outside every lumen"
        );
        assert!(in_order(&seq, names), "{names:?}: branch_at saw {seq:?}");
        let last = *names.last().expect("names");
        assert_eq!(
            samples.last().map(|s| s.branch),
            Some(id(last)),
            "{names:?}: the planner ends in the last branch"
        );
        assert_eq!(
            airway().branch_at(samples[samples.len() - 1].world_from_camera.translation_mm),
            Some(id(last)),
            "{names:?}: branch_at ends in the last branch"
        );
        let flown: Vec<Option<BranchId>> = f.route_branches().iter().map(|b| Some(*b)).collect();
        assert!(
            in_order(&flown, names),
            "{names:?}: route_branches {flown:?}"
        );
        // The planner's own branch agrees with branch_at on most frames (they differ only
        // near carinas, where two lumens meet).
        let agree = samples
            .iter()
            .filter(|s| airway().branch_at(s.world_from_camera.translation_mm) == Some(s.branch))
            .count();
        assert!(
            agree * 10 >= samples.len() * 8,
            "{names:?}: only {agree} of {} frames agree",
            samples.len()
        );
    }
}

#[test]
fn same_seed_same_poses_other_seed_other_poses() {
    let spec = route(&["Trachea", "RMB", "RIB", "RLL"]);
    let a = frames(&plan(airway(), &spec, 15.0, 11).expect("plans"));
    let b = frames(&plan(airway(), &spec, 15.0, 11).expect("plans"));
    assert_eq!(a, b);
    let c = frames(&plan(airway(), &spec, 15.0, 12).expect("plans"));
    assert_eq!(a.len(), c.len().min(a.len()).max(a.len().min(c.len())));
    let differ = a
        .iter()
        .zip(&c)
        .filter(|(x, y)| x.world_from_camera != y.world_from_camera)
        .count();
    assert!(differ * 2 > a.len().min(c.len()), "{differ} differ");
}

#[test]
fn survey_visits_every_lobe_from_the_trachea() {
    let mut spec = FlightSpec::new(FlightKind::Survey);
    spec.survey_depth = Some(SurveyDepth::Lobar);
    spec.start_mm = 60.0;
    spec.insertion_speed_mm_per_s = 10.0;
    spec.look_around_s = 0.5;
    let f = plan(airway(), &spec, 10.0, 5).expect("plans");
    let samples = frames(&f);
    assert_inside(&f, &samples, &spec);
    let tree = airway().tree();
    let mut lobes_seen: Vec<Lobe> = Vec::new();
    for s in &samples {
        let b = airway()
            .branch_at(s.world_from_camera.translation_mm)
            .expect("inside a branch");
        if let Some(l) = tree.branch(b).and_then(|b| b.lobe)
            && lobes_seen.last() != Some(&l)
        {
            lobes_seen.push(l);
        }
    }
    // Right lung first, each lobe entered once, in the default order.
    assert_eq!(lobes_seen, Lobe::ALL.to_vec());
    assert_eq!(samples[0].branch, id("Trachea"));
    assert!(
        f.route_branches()
            .iter()
            .filter(|&&b| b == id("Trachea"))
            .count()
            >= 2
    );
}

#[test]
fn segmental_survey_enters_every_segment() {
    let mut spec = FlightSpec::new(FlightKind::Survey);
    spec.survey_lobes = Some(vec![Lobe::RLL]);
    spec.insertion_speed_mm_per_s = 12.0;
    spec.start_mm = 80.0;
    let f = plan(airway(), &spec, 10.0, 6).expect("plans");
    let samples = frames(&f);
    assert_inside(&f, &samples, &spec);
    for seg in ["RB6", "RB7", "RB8", "RB9", "RB10"] {
        assert!(
            samples.iter().any(|s| s.branch == id(seg)),
            "the survey enters {seg}"
        );
    }
}

#[test]
fn withdrawal_goes_back_to_the_carina_and_enters_another_branch() {
    let mut spec = route(&["Trachea", "RMB", "RIB", "RLL"]);
    spec.start_mm = 80.0;
    spec.insertion_speed_mm_per_s = 9.0;
    spec.withdrawals.push(Withdrawal {
        start_s: 13.0,
        to: "Trachea".to_owned(),
        speed_mm_per_s: 35.0,
        then: vec!["LMB".to_owned(), "LLL".to_owned()],
    });
    let f = plan(airway(), &spec, 15.0, 4).expect("plans");
    let samples = frames(&f);
    assert_inside(&f, &samples, &spec);
    let seq = located(&samples);
    assert!(
        in_order(
            &seq,
            &[
                "Trachea", "RMB", "RIB", "RLL", "RMB", "Trachea", "LMB", "LLL"
            ]
        ),
        "{seq:?}"
    );
    let flown = f.route_branches();
    let pos = |n: &str| flown.iter().rposition(|&b| b == id(n)).expect("flown");
    assert!(
        pos("RLL") < pos("LMB") && pos("LMB") < pos("LLL"),
        "{flown:?}"
    );
    assert_eq!(samples.last().map(|s| s.branch), Some(id("LLL")));

    // Empty `then`: back down the same route.
    spec.withdrawals[0].to = "RMB".to_owned();
    spec.withdrawals[0].then.clear();
    let f = plan(airway(), &spec, 15.0, 4).expect("plans");
    let seq = located(&frames(&f));
    assert!(in_order(&seq, &["RLL", "RMB", "RIB", "RLL"]), "{seq:?}");
}

fn field_of(err: &FlightError) -> String {
    match err {
        FlightError::Spec(FlightSpecError::Invalid { field, .. })
        | FlightError::Spec(FlightSpecError::Conflict { field, .. })
        | FlightError::Invalid { field, .. }
        | FlightError::UnknownBranch { field, .. }
        | FlightError::NotBelow { field, .. }
        | FlightError::NotPassed { field, .. } => field.clone(),
    }
}

#[test]
fn bad_routes_name_the_entry() {
    let a = airway();
    let err = plan(a, &route(&["Trachea", "RMB", "RIB", "RBX"]), 15.0, 1).expect_err("spelling");
    assert_eq!(field_of(&err), "route[3]");
    let err = plan(a, &route(&["Trachea", "RMB", "LLL"]), 15.0, 1).expect_err("not below");
    assert_eq!(field_of(&err), "route[2]");
    assert!(
        err.to_string().contains("route[2]") && err.to_string().contains("RMB"),
        "{err}"
    );
    let err = plan(a, &route(&["RMB", "Trachea"]), 15.0, 1).expect_err("upwards");
    assert_eq!(field_of(&err), "route[1]");
    // A well-spelled name this airway lacks (only some patients have a given subsegment).
    let missing = ["RB1a", "RB1b", "RB1c", "LB1+2c", "LB3c", "RB10c", "LB10c"]
        .into_iter()
        .find(|n| a.tree().branch_by_name(n).is_none())
        .expect("the test airway lacks one of these subsegments");
    let err = plan(a, &route(&["Trachea", missing]), 15.0, 1).expect_err("missing");
    assert!(matches!(err, FlightError::UnknownBranch { .. }), "{err}");
    assert_eq!(field_of(&err), "route[1]");

    let mut spec = route(&["Trachea", "RMB", "RIB"]);
    spec.withdrawals.push(Withdrawal {
        start_s: 1.0,
        to: "RMB".to_owned(),
        speed_mm_per_s: 10.0,
        then: Vec::new(),
    });
    let err = plan(a, &spec, 15.0, 1).expect_err("not passed yet");
    assert_eq!(field_of(&err), "withdrawals[0].to");
    spec.withdrawals[0].to = "LMB".to_owned();
    let err = plan(a, &spec, 15.0, 1).expect_err("not on the path");
    assert_eq!(field_of(&err), "withdrawals[0].to");
    spec.withdrawals[0].to = "Trachea".to_owned();
    spec.withdrawals[0].start_s = 40.0;
    spec.withdrawals[0].then = vec!["LMB".to_owned(), "RB1".to_owned()];
    let err = plan(a, &spec, 15.0, 1).expect_err("then not below");
    assert_eq!(field_of(&err), "withdrawals[0].then[1]");

    let mut spec = route(&["Trachea"]);
    spec.start_mm = 299.0;
    assert_eq!(
        field_of(&plan(a, &spec, 15.0, 1).expect_err("start")),
        "start_mm"
    );
    assert_eq!(
        field_of(&plan(a, &route(&["Trachea"]), 0.0, 1).expect_err("fps")),
        "fps"
    );
}

#[test]
fn pauses_hold_the_position() {
    let mut spec = route(&["Trachea", "RMB", "RIB", "RLL"]);
    spec.start_mm = 60.0;
    spec.tremor_amplitude_mm = 0.0;
    spec.centerline_offset_fraction = 0.0;
    spec.pauses.push(Pause {
        start_s: 3.0,
        duration_s: 2.0,
    });
    let f = plan(airway(), &spec, 15.0, 2).expect("plans");
    let at = |t: f64| f.sample(t).world_from_camera.translation_mm;
    let held = at(3.05);
    for k in 0..20 {
        let t = 3.05 + 0.09 * f64::from(k);
        assert_eq!(at(t), held, "moved at t = {t}");
    }
    assert!(at(2.0).distance(held) > 1.0, "moving before the pause");
    assert!(at(6.5).distance(held) > 1.0, "moving after the pause");
    // The tremor and the offset go on during a pause, within their amplitudes.
    let mut spec = spec.clone();
    spec.tremor_amplitude_mm = 0.3;
    spec.centerline_offset_fraction = 0.25;
    let f = plan(airway(), &spec, 15.0, 2).expect("plans");
    let p0 = f.sample(3.05).world_from_camera.translation_mm;
    let r = airway().nearest_centerline(p0).expect("finite").radius_mm;
    for k in 0..20 {
        let p = f
            .sample(3.05 + 0.09 * f64::from(k))
            .world_from_camera
            .translation_mm;
        assert!(p.distance(p0) <= 2.0 * (0.3 + 0.25 * r) + 1e-3);
    }
}

#[test]
fn motion_is_smooth() {
    let mut spec = route(&["Trachea", "RMB", "RIB", "RLL", "RB9"]);
    spec.start_mm = 70.0;
    spec.insertion_speed_mm_per_s = 10.0;
    spec.look_around_s = 1.0;
    spec.breathing.amplitude_mm = 3.0;
    spec.withdrawals.push(Withdrawal {
        start_s: 10.0,
        to: "RMB".to_owned(),
        speed_mm_per_s: 20.0,
        then: vec!["RUL".to_owned()],
    });
    let fps = 30.0;
    let f = plan(airway(), &spec, fps, 9).expect("plans");
    let samples = frames(&f);
    assert_inside(&f, &samples, &spec);
    // Per-frame motion: the fastest insertion (withdrawal speed, +variation), tremor at its
    // top frequency, the lateral offset wandering at up to 0.2 Hz over the widest lumen, and
    // breathing; a factor 1.5 for the curve's arc length exceeding the centerline's at carinas.
    let tremor_rate =
        spec.tremor_amplitude_mm * std::f64::consts::TAU * 1.2 * spec.tremor_frequency_hz;
    let offset_rate = 2.0 * spec.centerline_offset_fraction * 9.0 * std::f64::consts::TAU * 0.2;
    let breathing_rate =
        spec.breathing.amplitude_mm * std::f64::consts::TAU * spec.breathing.rate_per_min / 60.0;
    let speed = 20.0 * (1.0 + spec.speed_variation);
    let bound = (1.5 * speed + tremor_rate + offset_rate + breathing_rate) / fps;
    let mut max_step = 0.0f64;
    let mut max_turn = 0.0f32;
    for w in samples.windows(2) {
        let step = f64::from(
            w[0].world_from_camera
                .translation_mm
                .distance(w[1].world_from_camera.translation_mm),
        );
        max_step = max_step.max(step);
        max_turn = max_turn.max(w[0].world_from_camera.angle_to(&w[1].world_from_camera));
    }
    assert!(max_step <= bound, "largest step {max_step} mm > {bound} mm");
    // Turning: the look-around swing peaks at 5.44 × look_around_deg / look_around_s (the
    // derivative of its profile), a leg switch turns the view by up to 180° with a smoothstep
    // (peak 1.5 × the mean rate), and steering along the path adds up to 90°/s.
    let turn_bound_deg =
        (5.44 * spec.look_around_deg / spec.look_around_s + 1.5 * 180.0 / SWITCH_DWELL_S + 90.0)
            / fps;
    assert!(
        f64::from(max_turn.to_degrees()) < turn_bound_deg,
        "largest turn {}° > {turn_bound_deg}°",
        max_turn.to_degrees()
    );
    // Continuous within a frame, for motion blur: 1 ms apart is at most a few hundredths.
    for i in (0..samples.len()).step_by(7) {
        let t = f.frame_time_s(i);
        let a = f.sample(t).world_from_camera;
        let b = f.sample(t + 1e-3).world_from_camera;
        assert!(
            a.translation_mm.distance(b.translation_mm) < 0.1,
            "jump at {t}"
        );
        assert!(a.angle_to(&b) < 0.01, "turn at {t}");
    }
}

#[test]
fn wall_approach_and_contact() {
    let mut spec = route(&["Trachea", "RMB", "RIB", "RLL", "RB9"]);
    spec.start_mm = 90.0;
    spec.insertion_speed_mm_per_s = 8.0;
    spec.duration_s = Some(14.0);
    spec.wall_events.push(WallEvent {
        kind: WallEventKind::Approach,
        start_s: 5.0,
        duration_s: 1.5,
        distance_mm: Some(1.0),
        side_deg: Some(90.0),
    });
    spec.wall_events.push(WallEvent {
        kind: WallEventKind::Contact,
        start_s: 8.0,
        duration_s: 1.2,
        distance_mm: None,
        side_deg: None,
    });
    let f = plan(airway(), &spec, 15.0, 7).expect("plans");
    assert_eq!(f.frame_count(), 210);
    let samples = frames(&f);
    assert_inside(&f, &samples, &spec);
    // At the middle of the approach the lens is 1 mm from the wall, on the image's right.
    let s = f.sample(5.75);
    let p = s.world_from_camera.translation_mm;
    let d = airway().distance_to_wall_mm(p).expect("mesh");
    assert!((d - 1.0).abs() < 0.05, "approach distance {d}");
    let wall = airway().nearest_wall(p).expect("mesh").point_mm;
    let in_camera = s.world_from_camera.inverse().transform_point(wall);
    assert!(in_camera.x > 0.0, "the wall is on the right: {in_camera}");
    // The contact: flagged only inside the event's window, touching the wall.
    let contact: Vec<&FlightSample> = samples.iter().filter(|s| s.wall_contact).collect();
    assert!(contact.len() >= 4, "{} contact frames", contact.len());
    for s in &contact {
        assert!(s.t_s >= 8.0 && s.t_s <= 9.2, "contact at {}", s.t_s);
        let d = airway()
            .distance_to_wall_mm(s.world_from_camera.translation_mm)
            .expect("mesh");
        assert!(d < 0.05, "contact {d} mm from the wall");
    }
}

#[test]
fn breathing_moves_the_anatomy_periodically() {
    let mut spec = route(&["Trachea", "LMB", "LLL", "LB9"]);
    spec.start_mm = 85.0;
    spec.duration_s = Some(16.0);
    spec.pauses.push(Pause {
        start_s: 2.0,
        duration_s: 10.0,
    });
    let still = plan(airway(), &spec, 15.0, 8).expect("plans");
    assert!(
        frames(&still)
            .iter()
            .all(|s| s.breathing_offset_mm == Vec3::ZERO)
    );
    spec.breathing.amplitude_mm = 5.0;
    spec.breathing.rate_per_min = 12.0;
    let f = plan(airway(), &spec, 15.0, 8).expect("plans");
    let samples = frames(&f);
    assert_inside(&f, &samples, &spec);
    let peak = samples
        .iter()
        .map(|s| s.breathing_offset_mm.length())
        .fold(0.0f32, f32::max);
    assert!(peak > 4.0 && peak < 5.5, "peak breathing offset {peak}");
    // During the pause the offset repeats every breath (5 s at 12 per minute).
    let a = f.sample(3.0).breathing_offset_mm;
    let b = f.sample(8.0).breathing_offset_mm;
    assert!(a.distance(b) < 1e-3, "{a} vs {b}");
    assert!(a.distance(f.sample(4.25).breathing_offset_mm) > 1.0);
    // The camera moves with it relative to the static airway.
    let still_p = still.sample(4.25).world_from_camera.translation_mm;
    let p = f.sample(4.25).world_from_camera.translation_mm;
    assert!(still_p.distance(p) > 2.0);
}

/// The `[flight]` sections of the bundled scenarios plan on their seed's tree (grown from the
/// scenario's preset and overrides), without a mesh so the test stays fast: this checks the
/// names, their order, the start and the scripted events against the tree.
#[test]
fn bundled_scenarios_plan() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/library");
    let mut entries: Vec<_> = std::fs::read_dir(&dir)
        .expect("the scenario library")
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    entries.sort();
    assert!(entries.len() >= 8, "{entries:?}");
    for path in entries {
        let text = std::fs::read_to_string(&path).expect("readable");
        let doc: toml::Table = toml::from_str(&text).expect("TOML");
        let seed = doc["scenario"]["seed"].as_integer().expect("seed") as u64;
        let mut params = TreeParams::adult();
        if let Some(airway) = doc.get("airway").and_then(|a| a.as_table()) {
            let preset = airway
                .get("preset")
                .and_then(|p| p.as_str())
                .unwrap_or("adult");
            let mut table: toml::Table =
                toml::Table::try_from(TreeParams::preset(preset).expect("a known preset"))
                    .expect("params serialise");
            for (k, v) in airway {
                if k != "preset" {
                    table.insert(k.clone(), v.clone());
                }
            }
            params = table.try_into().expect("overrides are TreeParams fields");
        }
        let fps = doc
            .get("camera")
            .and_then(|c| c.get("fps"))
            .and_then(|v| v.as_float())
            .unwrap_or(15.0);
        let spec: FlightSpec = doc["flight"].clone().try_into().expect("a flight spec");
        let tree = grow(&params, seed).expect("grows");
        let airway = Airway::new(tree, TriMesh::default()).expect("valid");
        let f =
            plan(&airway, &spec, fps, seed).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        if let FlightKind::Route = spec.kind {
            // The flight follows its route in order, to its end, within its duration.
            let flown = f.route_branches();
            let mut it = flown.iter();
            let reached = spec
                .route
                .iter()
                .take_while(|n| {
                    let want = airway.tree().branch_by_name(n).map(|b| b.id);
                    it.any(|b| Some(*b) == want)
                })
                .count();
            // Every route ends at its last named branch: a duration too short for the route
            // (or a withdrawal that starts too early) would silently cut it off.
            assert_eq!(
                reached,
                spec.route.len(),
                "{}: reached {reached} of {} route names (flown {:?})",
                path.display(),
                spec.route.len(),
                flown
                    .iter()
                    .filter_map(|b| airway.tree().branch(*b).map(|b| b.name.clone()))
                    .collect::<Vec<_>>()
            );
        }
        assert!(f.frame_count() > 10, "{}", path.display());
    }
}

#[test]
fn looks_around_at_each_carina() {
    let mut spec = route(&["Trachea", "RMB", "RIB", "RLL"]);
    spec.start_mm = 70.0;
    spec.insertion_speed_mm_per_s = 8.0;
    spec.tremor_amplitude_mm = 0.0;
    spec.centerline_offset_fraction = 0.0;
    spec.roll_wander_deg = 0.0;
    spec.look_around_s = 2.0;
    spec.look_around_deg = 30.0;
    let f = plan(airway(), &spec, 30.0, 1).expect("plans");
    let samples = frames(&f);
    assert_inside(&f, &samples, &spec);
    // Holds: runs of frames with the same position, at least 1.5 s long.
    let mut holds: Vec<(usize, usize)> = Vec::new();
    let mut start = 0;
    for i in 1..=samples.len() {
        let same = i < samples.len()
            && samples[i].world_from_camera.translation_mm
                == samples[start].world_from_camera.translation_mm;
        if !same {
            if i - start >= 45 {
                holds.push((start, i));
            }
            start = i;
        }
    }
    // The carinas at the ends of the trachea, RMB and RIB are passed on the way to RLL (the
    // last hold is the end of the route).
    assert!(holds.len() >= 3, "{holds:?}");
    for &(a, b) in &holds[..3] {
        let swing = samples[a..b]
            .iter()
            .map(|s| s.world_from_camera.angle_to(&samples[a].world_from_camera))
            .fold(0.0f32, f32::max)
            .to_degrees();
        assert!((swing - 30.0).abs() < 3.0, "a look-around swings {swing}°");
        // It ends where it started.
        let back = samples[b - 1]
            .world_from_camera
            .angle_to(&samples[a].world_from_camera)
            .to_degrees();
        assert!(back < 2.0, "{back}° off after the look-around");
    }
}

#[test]
fn roll_turns_the_image_about_the_optical_axis() {
    let mut spec = route(&["Trachea", "RMB", "RIB"]);
    spec.start_mm = 70.0;
    spec.roll_wander_deg = 0.0;
    let upright = plan(airway(), &spec, 15.0, 2).expect("plans");
    spec.roll_deg = 90.0;
    let rolled = plan(airway(), &spec, 15.0, 2).expect("plans");
    for t in [0.0, 2.0, 5.0] {
        let a = upright.sample(t).world_from_camera;
        let b = rolled.sample(t).world_from_camera;
        assert!(
            a.forward().angle_between(b.forward()) < 1e-3,
            "same view direction at {t}"
        );
        let down_a = a.transform_vector(Vec3::Y);
        let down_b = b.transform_vector(Vec3::Y);
        let angle = down_a.angle_between(down_b).to_degrees();
        assert!((angle - 90.0).abs() < 0.5, "rolled by {angle}° at {t}");
    }
    // Roll 0 at the start of the trachea holds the image's down towards the patient's back
    // (posterior, +y in LPS).
    let down = upright
        .sample(0.0)
        .world_from_camera
        .transform_vector(Vec3::Y);
    assert!(down.y > 0.8, "image down is {down}");
}

#[test]
fn tip_bend_is_limited() {
    let mut spec = route(&["Trachea", "RMB", "RUL"]);
    spec.start_mm = 80.0;
    spec.tip_bend_max_deg = 20.0;
    spec.look_ahead_mm = 30.0;
    let f = plan(airway(), &spec, 15.0, 3).expect("plans");
    let samples = frames(&f);
    assert_inside(&f, &samples, &spec);
    // The view stays near the local centerline direction: the bend limit plus the shaft's lag
    // behind the centerline tangent at the sharp upper-lobe take-off.
    for s in &samples {
        let pose = s.world_from_camera;
        let hit = airway()
            .nearest_centerline(pose.translation_mm)
            .expect("finite");
        let angle = pose.forward().angle_between(hit.tangent).to_degrees();
        assert!(
            angle < 20.0 + 45.0,
            "view {angle}° off the centerline at {}",
            s.t_s
        );
    }
    let max_angle = samples
        .iter()
        .map(|s| {
            let pose = s.world_from_camera;
            let hit = airway()
                .nearest_centerline(pose.translation_mm)
                .expect("finite");
            pose.forward().angle_between(hit.tangent).to_degrees()
        })
        .fold(0.0f32, f32::max);
    spec.tip_bend_max_deg = 90.0;
    let free = plan(airway(), &spec, 15.0, 3).expect("plans");
    let free_max = frames(&free)
        .iter()
        .map(|s| {
            let pose = s.world_from_camera;
            let hit = airway()
                .nearest_centerline(pose.translation_mm)
                .expect("finite");
            pose.forward().angle_between(hit.tangent).to_degrees()
        })
        .fold(0.0f32, f32::max);
    assert!(
        free_max > max_angle + 5.0,
        "limited {max_angle}°, free {free_max}°"
    );
}
