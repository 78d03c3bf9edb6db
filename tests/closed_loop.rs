//! The closed loop end to end: fly a clean route over the fixture airway, make perturbed cues,
//! track, and check the outputs and the expectations.

use bronchosim::pose::read_tum;
use bronchosim_scenarios::run::{RunOptions, run};
use bronchosim_tracker::metrics::{TrajectoryMetrics, frame_errors};

use crate::fixtures::{SEED, airway_dir};

fn scenario(extra: &str) -> bronchosim_scenarios::Scenario {
    let text = format!(
        r#"schema = 1

[scenario]
name = "closed-loop-fixture"
seed = {SEED}

[airway]
path = "{airway}"

[flight]
kind = "route"
route = ["Trachea", "RMB", "RIB"]
start_mm = 60.0
insertion_speed_mm_per_s = 10.0
frames = 45
{extra}"#,
        airway = airway_dir().display()
    );
    bronchosim_scenarios::from_str(&text, "closed-loop.toml").expect("scenario")
}

/// `[cues]` with every error switched off: the network outputs of a perfect model.
const PERFECT_CUES: &str = "
[cues.depth]
scale_drift = 0.0
shift_drift = 0.0
warp_amplitude = 0.0
blur_px = 0.0
noise = 0.0
hole_fraction = 0.0

[cues.landmarks]
miss_base = 0.0
miss_distance_mm = 1000.0
min_apparent_frac = 0.0
false_alarm_rate = 0.0
position_noise_frac = 0.0
swap_onset = 0.0
";

#[test]
fn perfect_cues_track_a_clean_route_within_5_mm() {
    let s = scenario(&format!("{PERFECT_CUES}\n[expect]\nsr5_min = 1.0\n"));
    let root = tempfile::tempdir().expect("tempdir");
    let summary = run(
        &s,
        &root.path().join("run"),
        &RunOptions::default(),
        &|_| {},
    )
    .expect("run");
    let r = &summary.report;
    assert_eq!(r.sr5, 1.0, "{r:#?}");
    assert!(r.expect_missed.is_empty());
    assert_eq!(r.failed_frames, 0, "{r:#?}");
}

#[test]
fn a_clean_route_tracks_and_the_files_agree_with_the_metrics() {
    // Default (realistic) cues: errors like a real network's, so not every frame is under 5 mm.
    let s = scenario("\n[expect]\nsr10_min = 0.9\n");
    let root = tempfile::tempdir().expect("tempdir");
    let out = root.path().join("run");
    let summary = run(&s, &out, &RunOptions::default(), &|_| {}).expect("run");
    let r = &summary.report;
    assert_eq!(r.frames, 45);
    assert!(r.sr10 >= 0.9, "SR-10 {} on a clean route: {r:#?}", r.sr10);
    assert!(r.expect_missed.is_empty(), "{:?}", r.expect_missed);
    // The cue calibration is measured and near its documented targets.
    let absrel = r.cue_quality.depth_absrel.expect("depth AbsRel measured");
    assert!((0.03..0.15).contains(&absrel), "AbsRel {absrel}");
    let f1 = r.cue_quality.landmark_f1.expect("landmark F1 measured");
    assert!((0.7..=1.0).contains(&f1), "F1 {f1}");
    // gt.tum and est.tum reproduce the reported ATE (what evo_ape computes from them).
    let gt = read_tum(&out.join("gt.tum")).expect("gt.tum");
    let est = read_tum(&out.join("est.tum")).expect("est.tum");
    let m = TrajectoryMetrics::from_errors(&frame_errors(&gt, &est)).expect("metrics");
    assert!(
        (m.ate_mean_mm - r.ate_mean_mm).abs() < 1e-3,
        "{} vs {}",
        m.ate_mean_mm,
        r.ate_mean_mm
    );
    assert_eq!(m.sr5, r.sr5);
    let csv = std::fs::read_to_string(out.join("errors.csv")).expect("errors.csv");
    assert_eq!(csv.lines().count(), 46);
    assert!(
        csv.starts_with("index,t,error_mm,angle_deg,degraded,branch_true,branch_est,cost,reinit")
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).expect("json"))
            .expect("metrics.json");
    for key in [
        "frames",
        "ate_mean_mm",
        "ate_std_mm",
        "ate_rmse_mm",
        "sr5",
        "sr10",
        "filtered",
        "reinit_count",
        "recovery_frames",
        "ms_per_frame",
        "cue_quality",
    ] {
        assert!(json.get(key).is_some(), "metrics.json lacks {key}");
    }
}

#[test]
fn missed_expectations_are_reported_and_ablations_switch_terms_off() {
    // SR-5 cannot exceed 1: asking for a mean error under 1 µm must miss.
    let s = scenario("\n[expect]\nate_mean_max_mm = 0.001\n");
    let root = tempfile::tempdir().expect("tempdir");
    let options = RunOptions {
        no_depth: true,
        no_reinit: true,
        ..RunOptions::default()
    };
    let summary = run(&s, &root.path().join("run"), &options, &|_| {}).expect("run");
    let r = &summary.report;
    assert_eq!(r.expect_missed.len(), 1, "{:?}", r.expect_missed);
    assert_eq!(r.expect_missed[0].field, "ate_mean_max_mm");
    assert!(!r.method.depth && r.method.landmarks && !r.method.reinit);
    assert_eq!(r.reinit_count, 0);
}
