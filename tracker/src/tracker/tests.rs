//! Tracker tests on a grown adult airway (coarse mesh) with perfect cues: the cost's minimum at
//! the truth, a clean flight, recovery after a teleport, and bad cues that must not panic.

use bronchosim::camera::Camera;
use bronchosim::pose::Pose;
use glam::{Quat, Vec3};
use rand::Rng;

use super::*;
use crate::cues::{DepthCue, DepthKind, LandmarkDetection};
use crate::metrics::pose_error;
use crate::testkit::{flight, map, perfect_cues};
use crate::voting::locate;

/// Frames of the tests: the real lens at 64×64, so the cues are cheap in dev builds (the bench
/// runs 256×256).
fn frame_camera() -> Camera {
    Camera::default_bronchoscope()
        .scaled(64, 64)
        .expect("valid camera")
}

/// The settings under test: the defaults.
fn test_params() -> TrackerParams {
    TrackerParams::default()
}

#[test]
fn cost_at_truth_is_below_every_random_perturbation() {
    let camera = frame_camera();
    let params = TrackerParams::default();
    let poses = flight(40, 1.5, 30.0);
    let mut rng = bronchosim::seed::stream(1, "tracker.test.perturb", 0);
    for &k in &[0usize, 20, 39] {
        let truth = poses[k];
        let cues = perfect_cues(&camera, &truth);
        let mut tracker = Tracker::new(map(), &camera, &params, truth).expect("tracker");
        let branch = map().nearest_branch(truth.translation_mm);
        let (at_truth, terms) = tracker.cost_at(&cues, &truth, branch);
        // Not exactly 0: the cue is box-averaged over each grid cell, the render point-sampled.
        assert!(terms.depth.is_some_and(|d| d < 0.02), "{terms:?}");
        assert!(terms.landmarks.is_some_and(|l| l == 0.0), "{terms:?}");
        for _ in 0..100 {
            // 1–4 mm and 1–6° in random directions: perturbations a tracker must tell apart.
            let dir = Vec3::new(rng.random(), rng.random(), rng.random()) * 2.0 - 1.0;
            let axis = Vec3::new(rng.random(), rng.random(), rng.random()) * 2.0 - 1.0;
            let shift_mm = rng.random_range(1.0..4.0f32);
            let angle_rad = rng.random_range(1.0..6.0f32).to_radians();
            let perturbed = Pose::new(
                Quat::from_axis_angle(axis.normalize_or(Vec3::X), angle_rad) * truth.rotation,
                truth.translation_mm + dir.normalize_or(Vec3::Z) * shift_mm,
            );
            let (cost, _) = tracker.cost_at(&cues, &perturbed, branch);
            assert!(
                cost > at_truth,
                "frame {k}: perturbed cost {cost} <= {at_truth} at the truth ({shift_mm} mm, {angle_rad} rad)"
            );
        }
    }
}

#[test]
fn clean_flight_with_perfect_cues_tracks_within_5_mm() {
    let camera = frame_camera();
    let params = test_params();
    let poses = flight(40, 1.5, 30.0);
    let mut tracker = Tracker::new(map(), &camera, &params, poses[0]).expect("tracker");
    let mut worst: f64 = 0.0;
    for (k, truth) in poses.iter().enumerate() {
        let est = tracker.track(Some(&perfect_cues(&camera, truth)));
        let (error_mm, angle_deg) = pose_error(truth, &est.world_from_camera);
        if std::env::var_os("TRACK_DEBUG").is_some() {
            eprintln!(
                "{k} err {error_mm:.2} mm {angle_deg:.1} deg cost {:.3} ev {} {:?} {:?}",
                est.cost, est.evaluations, est.branch_voted, est.terms
            );
        }
        assert!(
            error_mm < 5.0,
            "frame {k}: {error_mm} mm, {angle_deg} deg, {est:?}"
        );
        assert!(!est.failed, "frame {k}: {est:?}");
        worst = worst.max(error_mm);
    }
    assert!(worst < 5.0);
}

#[test]
fn teleported_estimate_recovers_within_15_frames() {
    let camera = frame_camera();
    let params = test_params();
    let poses = flight(40, 1.5, 30.0);
    let mut tracker = Tracker::new(map(), &camera, &params, poses[0]).expect("tracker");
    for truth in &poses[..5] {
        tracker.track(Some(&perfect_cues(&camera, truth)));
    }
    // Teleport the estimate into the left main bronchus, facing back up.
    let lmb = map()
        .centerline(map().branch_id("LMB").expect("LMB"))
        .expect("centerline");
    let (eye, tangent) = lmb.at_fraction(0.5).expect("point");
    tracker.set_estimate(crate::cost::facing(eye, -tangent, 1.0).expect("pose"));
    let mut recovered_at = None;
    let mut any_reinit = false;
    for (k, truth) in poses[5..].iter().enumerate() {
        let est = tracker.track(Some(&perfect_cues(&camera, truth)));
        any_reinit |= est.reinit;
        let (error_mm, _) = pose_error(truth, &est.world_from_camera);
        if std::env::var_os("TRACK_DEBUG").is_some() {
            eprintln!(
                "teleport {k}: {error_mm:.2} mm cost {:.3} reinit {} failed {} ev {} {:?}",
                est.cost, est.reinit, est.failed, est.evaluations, est.terms
            );
        }
        if error_mm < 5.0 && recovered_at.is_none() {
            recovered_at = Some(k);
        }
        if k >= 15 {
            break;
        }
    }
    assert!(any_reinit, "recovery should come from a re-initialisation");
    assert!(
        recovered_at.is_some_and(|k| k < 15),
        "recovered at {recovered_at:?}"
    );
}

#[test]
fn bad_cues_fail_the_frame_without_panicking_and_tracking_goes_on() {
    let camera = frame_camera();
    let params = test_params();
    let poses = flight(8, 1.5, 30.0);
    let mut tracker = Tracker::new(map(), &camera, &params, poses[0]).expect("tracker");
    let good = tracker.track(Some(&perfect_cues(&camera, &poses[0])));
    assert!(!good.failed, "{good:?}");
    let nan_depth = Cues {
        depth: Some(DepthCue {
            width: 64,
            height: 64,
            values: vec![f32::NAN; 64 * 64],
            kind: DepthKind::Disparity,
        }),
        landmarks: Vec::new(),
    };
    let wrong_size = Cues {
        depth: Some(DepthCue {
            width: 64,
            height: 64,
            values: vec![1.0; 10],
            kind: DepthKind::Relative,
        }),
        landmarks: vec![LandmarkDetection {
            branch: "NoSuchBranch".into(),
            score: f32::NAN,
            u: f32::INFINITY,
            v: 0.0,
        }],
    };
    let held = tracker.estimate();
    for cues in [
        None,
        Some(&nan_depth),
        Some(&Cues::default()),
        Some(&wrong_size),
    ] {
        let est = tracker.track(cues);
        assert!(est.failed, "{est:?}");
        assert_eq!(est.world_from_camera, held);
        assert_eq!(est.evaluations, 0);
    }
    // NaN inside an otherwise good depth cue is a hole, not a failure.
    let mut holey = perfect_cues(&camera, &poses[1]);
    if let Some(d) = holey.depth.as_mut() {
        for v in d.values.iter_mut().step_by(7) {
            *v = f32::NAN;
        }
    }
    let est = tracker.track(Some(&holey));
    assert!(!est.failed, "{est:?}");
    let (error_mm, _) = pose_error(&poses[1], &est.world_from_camera);
    assert!(error_mm < 5.0, "{error_mm} mm");
}

#[test]
fn voting_places_the_camera_in_the_common_ancestor_of_what_it_sees() {
    let m = map();
    let idx = |n: &str| m.landmark_index(n).expect(n);
    let id = |n: &str| m.branch_id(n).expect(n);
    let at = |d: &[(&str, f64)]| locate(m, d.iter().map(|&(n, s)| (idx(n), s))).map(|v| v.branch);
    assert_eq!(
        at(&[("Trachea", 1.0), ("RMB", 1.0), ("LMB", 1.0)]),
        Some(id("Trachea"))
    );
    assert_eq!(at(&[("RMB", 1.0), ("LMB", 1.0)]), Some(id("Trachea")));
    assert_eq!(at(&[("RUL", 1.0), ("RIB", 1.0)]), Some(id("RMB")));
    assert_eq!(at(&[("RIB", 0.9)]), Some(id("RIB")));
    // A weak false alarm on the left does not lift the location out of the right lung.
    assert_eq!(
        at(&[("RMB", 1.0), ("RUL", 1.0), ("RIB", 1.0), ("LB6", 0.3)]),
        Some(id("RMB"))
    );
    assert_eq!(at(&[]), None);

    let mut voter = BranchVoter::new(3);
    let vote = |n: &str| locate(m, [(idx(n), 1.0)]);
    voter.push(vote("RMB"));
    voter.push(vote("RMB"));
    voter.push(vote("LMB"));
    assert_eq!(voter.winner(), Some(id("RMB")));
    voter.push(vote("LMB"));
    assert_eq!(
        voter.winner(),
        Some(id("LMB")),
        "the oldest RMB vote left the window"
    );
    assert_eq!(voter.support(id("LMB")), 2);
    assert_eq!(voter.support(id("RMB")), 1);
    assert_eq!(voter.support(id("Trachea")), 0);
    voter.push(None);
    voter.push(None);
    voter.push(None);
    assert_eq!(voter.winner(), None, "an empty window names nothing");
    assert_eq!(voter.support(id("LMB")), 0);
}

/// Perfect depth of `pose` with a single detection of `branch` (a false alarm when the camera
/// cannot see it), in the middle of the frame.
fn lone_detection(camera: &Camera, pose: &Pose, branch: &str) -> Cues {
    let mut cues = perfect_cues(camera, pose);
    cues.landmarks = vec![LandmarkDetection {
        branch: branch.into(),
        score: 0.9,
        u: camera.width as f32 / 2.0,
        v: camera.height as f32 / 2.0,
    }];
    cues
}

#[test]
fn a_lone_false_alarm_does_not_trigger_a_reinitialisation() {
    let camera = frame_camera();
    let poses = flight(10, 1.0, 30.0);
    // Frames without detections empty the window, then one frame names a far branch: with
    // `reinit_min_votes = 1` the tracker searches that branch, with the default (2) it holds.
    let run = |min_votes: usize| {
        let params = TrackerParams {
            reinit_min_votes: min_votes,
            ..test_params()
        };
        let mut tracker = Tracker::new(map(), &camera, &params, poses[0]).expect("tracker");
        for truth in &poses[..6] {
            let mut cues = perfect_cues(&camera, truth);
            cues.landmarks.clear();
            tracker.track(Some(&cues));
        }
        tracker.track(Some(&lone_detection(&camera, &poses[6], "LB6")))
    };
    let paper = run(1);
    let (jump_mm, _) = pose_error(&poses[6], &paper.world_from_camera);
    assert!(
        paper.reinit && jump_mm > 20.0,
        "the paper's rule re-initialises into LB6 on the false alarm: {jump_mm} mm, {paper:?}"
    );
    let held = run(2);
    assert!(!held.reinit, "{held:?}");
    assert!(
        held.evaluations <= test_params().max_evaluations + 2,
        "no re-initialisation search: {held:?}"
    );
    let (error_mm, _) = pose_error(&poses[6], &held.world_from_camera);
    assert!(error_mm < 5.0, "{error_mm} mm");
}

#[test]
fn the_motion_prior_holds_the_search_near_its_start() {
    let camera = frame_camera();
    let poses = flight(4, 1.0, 30.0);
    let truth = poses[2];
    // The estimate 3 mm off the truth, sideways: the cues pull it back unless the prior
    // (absurdly strong here) holds it.
    let side = truth.transform_vector(Vec3::X) * 3.0;
    let start = Pose::new(truth.rotation, truth.translation_mm + side);
    let error_from = |alpha_motion: f64| {
        let params = TrackerParams {
            alpha_motion,
            motion_model: false,
            ..test_params()
        };
        let mut tracker = Tracker::new(map(), &camera, &params, start).expect("tracker");
        let est = tracker.track(Some(&perfect_cues(&camera, &truth)));
        pose_error(&truth, &est.world_from_camera).0
    };
    let free = error_from(0.0);
    let held = error_from(1.0);
    assert!(
        free < 1.5,
        "without the prior the search finds the truth: {free} mm"
    );
    assert!(
        held > 2.0,
        "a strong prior keeps the estimate near its start: {held} mm"
    );
    let weak = error_from(1e-3);
    assert!(
        weak < 1.5,
        "the default-sized prior does not stop a real correction: {weak} mm"
    );
}

#[test]
fn a_far_vote_does_not_drag_the_centerline_term_off_the_estimates_branch() {
    let camera = frame_camera();
    let poses = flight(8, 1.0, 30.0);
    // Every frame names LB6 (a false alarm the window then votes for) while the camera flies
    // down the trachea; without re-initialisation the search stays where the cues are.
    let params = TrackerParams {
        reinit: false,
        ..test_params()
    };
    let mut tracker = Tracker::new(map(), &camera, &params, poses[0]).expect("tracker");
    let mut last = None;
    for truth in &poses {
        last = Some(tracker.track(Some(&lone_detection(&camera, truth, "LB6"))));
    }
    let last = last.expect("frames");
    assert_eq!(last.branch_voted.as_deref(), Some("LB6"), "{last:?}");
    // The term takes the best of the voted branch's neighbourhood and the estimate's own, so
    // it is the trachea's (small), not LB6's capped penalty.
    let centerline = last.terms.centerline.expect("the term is on");
    assert!(
        centerline < 0.5 * params.centerline_cap,
        "centerline term {centerline} against a cap of {}",
        params.centerline_cap
    );
    let (error_mm, _) = pose_error(&poses[7], &last.world_from_camera);
    assert!(error_mm < 5.0, "{error_mm} mm, {last:?}");
}

#[test]
fn the_motion_prior_is_centred_on_the_prediction() {
    // Two frames 1.5 mm apart sideways (a motion the cues observe well, so the estimates follow
    // it) set up a velocity; the third frame's cues show the second pose again (the scope
    // stopped), so the held estimate costs less than the prediction and the search starts from
    // it. A prior this strong then puts the estimate at its centre: the held pose when centred
    // on the start, the predicted one 1.5 mm on when centred on the prediction.
    let camera = frame_camera();
    let first = flight(1, 1.0, 30.0)[0];
    let side = first.transform_vector(Vec3::X) * 1.5;
    let second = Pose::new(first.rotation, first.translation_mm + side);
    let after_stop = |prior_at_prediction: bool| {
        let params = TrackerParams {
            prior_at_prediction,
            ..test_params()
        };
        let mut tracker = Tracker::new(map(), &camera, &params, first).expect("tracker");
        let e0 = tracker.track(Some(&perfect_cues(&camera, &first)));
        let e1 = tracker.track(Some(&perfect_cues(&camera, &second)));
        assert!(!e1.failed);
        let moved = e1.world_from_camera.translation_mm - e0.world_from_camera.translation_mm;
        assert!(
            moved.dot(side) > 1.5 * 1.5 * 0.8,
            "the estimate follows: {moved:?}"
        );
        tracker.params.alpha_motion = 1.0;
        let e2 = tracker.track(Some(&perfect_cues(&camera, &second)));
        let step = e2.world_from_camera.translation_mm - e1.world_from_camera.translation_mm;
        (step.length(), step.dot(moved) / moved.length_squared())
    };
    let (at_start, _) = after_stop(false);
    assert!(
        at_start < 0.3,
        "centred on the held start, the estimate stays: moved {at_start} mm"
    );
    let (_, along) = after_stop(true);
    assert!(
        (0.8..1.2).contains(&along),
        "centred on the prediction, the estimate repeats the last step: {along} of it"
    );
}

#[test]
fn a_location_reaches_the_unnamed_trunks_below_it() {
    let m = map();
    let tree = m.tree();
    let mut region = Vec::new();
    let mut trunks = 0;
    for b in &tree.branches {
        let named_below = |id: BranchId| {
            let mut stack = vec![id];
            while let Some(x) = stack.pop() {
                let x = tree.branch(x).expect("branch");
                if x.id != id && x.name.is_some() {
                    return true;
                }
                stack.extend(x.children.iter().copied());
            }
            false
        };
        let is_trunk = b.name.is_none() && named_below(b.id);
        trunks += usize::from(is_trunk);
        let Some(parent) = m.named_parent(b.id) else {
            continue;
        };
        m.location_region(parent, &mut region);
        assert_eq!(region[0], parent);
        // A trunk sits in its named ancestor's region when every branch between them is a
        // trunk too, which holds for all of them: trunks only hang below names or trunks.
        assert_eq!(
            region.contains(&b.id),
            is_trunk,
            "branch {} under {:?}",
            b.id,
            m.branch_name(parent)
        );
    }
    assert!(
        trunks > 0,
        "the adult template has unnamed trunks (the basal trunks at least)"
    );
    // Below a subsegment every branch is unnamed and no name follows: its region is itself.
    let rb1a = m.branch_id("RB1a").expect("RB1a");
    m.location_region(rb1a, &mut region);
    assert_eq!(region, [rb1a]);
}

#[test]
fn a_camera_in_an_unnamed_trunk_is_recovered_by_reinitialisation() {
    // The trunk's landmarks are its named descendants', so the vote names the trunk's named
    // parent; the hypotheses must reach below it to find the camera.
    let m = map();
    let trunk = m
        .tree()
        .branches
        .iter()
        .filter(|b| b.name.is_none() && b.length_mm() > 8.0)
        .find(|b| {
            m.named_parent(b.id).is_some_and(|p| {
                let mut region = Vec::new();
                m.location_region(p, &mut region);
                region.contains(&b.id)
            })
        })
        .expect("a trunk at least 8 mm long");
    let (eye_mm, tangent) = m
        .centerline(trunk.id)
        .and_then(|c| c.at_fraction(0.55))
        .expect("centerline point");
    let camera = frame_camera();
    let truth = crate::cost::facing(eye_mm, tangent, 0.4).expect("pose");
    let lmb = m.centerline(m.branch_id("LMB").expect("LMB")).expect("LMB");
    let (far_mm, far_tangent) = lmb.at_fraction(0.5).expect("point");
    let params = test_params();
    let mut tracker = Tracker::new(
        map(),
        &camera,
        &params,
        crate::cost::facing(far_mm, -far_tangent, 1.0).expect("pose"),
    )
    .expect("tracker");
    let cues = perfect_cues(&camera, &truth);
    let mut errors = Vec::new();
    for _ in 0..6 {
        let est = tracker.track(Some(&cues));
        errors.push(pose_error(&truth, &est.world_from_camera).0);
    }
    assert!(
        errors.last().is_some_and(|&e| e < 3.0),
        "trunk {} under {:?}: errors {errors:?}",
        trunk.id,
        m.named_parent(trunk.id).and_then(|p| m.branch_name(p))
    );
}

#[test]
fn a_long_branch_gets_a_hypothesis_every_spacing() {
    let params = TrackerParams {
        reinit_positions: 3,
        reinit_spacing_mm: 15.0,
        ..TrackerParams::default()
    };
    let tracker =
        Tracker::new(map(), &frame_camera(), &params, flight(2, 1.0, 0.0)[0]).expect("tracker");
    // A branch up to three spacings long keeps the three positions of the paper-like rule.
    assert_eq!(tracker.spaced_positions(45.0), None);
    assert_eq!(tracker.spaced_positions(10.0), None);
    assert_eq!(tracker.spaced_positions(45.1), Some(4));
    assert_eq!(tracker.spaced_positions(110.0), Some(8));
    assert_eq!(
        tracker.spaced_positions(10_000.0),
        Some(MAX_POSITIONS_PER_BRANCH)
    );
    let off = TrackerParams {
        reinit_spacing_mm: 0.0,
        ..params
    };
    let tracker =
        Tracker::new(map(), &frame_camera(), &off, flight(2, 1.0, 0.0)[0]).expect("tracker");
    assert_eq!(tracker.spaced_positions(110.0), None);
}

#[test]
fn a_camera_near_the_carina_is_recovered_by_the_spaced_trachea_hypotheses() {
    // The paper-like three positions at 25, 50 and 75 % of the test airway's 122-mm trachea
    // leave cameras at 90 % and 96 % 18 and 26 mm from the nearest hypothesis, further than a
    // refinement reaches along a straight tube's axis: they end 32–38 mm off (in a main
    // bronchus). One position every `reinit_spacing_mm` (10 mm) ends within a millimetre.
    let m = map();
    let trachea = m
        .centerline(m.branch_id("Trachea").expect("Trachea"))
        .expect("centerline");
    let camera = frame_camera();
    let lmb = m.centerline(m.branch_id("LMB").expect("LMB")).expect("LMB");
    let (far_mm, far_tangent) = lmb.at_fraction(0.5).expect("point");
    let error_after_six_frames = |params: &TrackerParams, fraction: f32| {
        let (eye_mm, tangent) = trachea.at_fraction(fraction).expect("point");
        let truth = crate::cost::facing(eye_mm, tangent, 0.4).expect("pose");
        let start = crate::cost::facing(far_mm, -far_tangent, 1.0).expect("pose");
        let mut tracker = Tracker::new(m, &camera, params, start).expect("tracker");
        let cues = perfect_cues(&camera, &truth);
        let mut error_mm = f64::INFINITY;
        for _ in 0..6 {
            let est = tracker.track(Some(&cues));
            error_mm = pose_error(&truth, &est.world_from_camera).0;
        }
        error_mm
    };
    let paper_like = TrackerParams {
        reinit_spacing_mm: 0.0,
        ..test_params()
    };
    for fraction in [0.9, 0.96] {
        let spaced = error_after_six_frames(&test_params(), fraction);
        let three = error_after_six_frames(&paper_like, fraction);
        assert!(
            spaced < 3.0 && three > 5.0,
            "camera at {fraction} of the trachea: {spaced:.2} mm with the spacing, {three:.2} mm \
             with three positions"
        );
    }
}

#[test]
fn a_camera_looking_off_the_branch_is_recovered_by_the_landmark_aligned_hypotheses() {
    // A camera halfway down a main bronchus or the intermediate bronchus, looking 25° off the
    // branch direction (as a scope looking about does), with the estimate teleported to the
    // other lung. The facing hypotheses start too far in angle for a refinement: 7 of these 8
    // cameras end 22–31 mm off after six frames. Turned to the frame's landmarks, every one
    // ends within 3 mm.
    let m = map();
    let camera = frame_camera();
    let lmb = m.centerline(m.branch_id("LMB").expect("LMB")).expect("LMB");
    let (far_mm, far_tangent) = lmb.at_fraction(0.5).expect("point");
    let (mut facing_lost, mut cases) = (0, 0);
    for name in ["RMB", "RIB"] {
        let centerline = m.centerline(m.branch_id(name).expect(name)).expect(name);
        let (eye_mm, tangent) = centerline.at_fraction(0.5).expect("point");
        for k in 0..4 {
            let side =
                Quat::from_axis_angle(tangent, 1.5 * k as f32) * tangent.any_orthonormal_vector();
            let forward = Quat::from_axis_angle(side, 25f32.to_radians()) * tangent;
            let truth = crate::cost::facing(eye_mm, forward, 0.4).expect("pose");
            let cues = perfect_cues(&camera, &truth);
            let error_after_six_frames = |params: &TrackerParams| {
                let start = crate::cost::facing(far_mm, -far_tangent, 1.0).expect("pose");
                let mut tracker = Tracker::new(m, &camera, params, start).expect("tracker");
                let mut error_mm = f64::INFINITY;
                for _ in 0..6 {
                    let est = tracker.track(Some(&cues));
                    error_mm = pose_error(&truth, &est.world_from_camera).0;
                }
                error_mm
            };
            let aligned = error_after_six_frames(&test_params());
            let facing_only = error_after_six_frames(&TrackerParams {
                reinit_align_prior: 0.0,
                ..test_params()
            });
            assert!(
                aligned < 3.0,
                "{name}, direction {k}: {aligned:.2} mm with alignment"
            );
            facing_lost += usize::from(facing_only > 10.0);
            cases += 1;
        }
    }
    assert!(
        facing_lost * 4 >= cases * 3,
        "facing hypotheses alone lost only {facing_lost} of {cases} cameras: the test no longer \
         needs the alignment"
    );
}
