//! End-to-end checks of the `bronchosim` binary for the input problems of the second audit: each
//! runs the binary as a user would and checks the exit code, that the message names the file
//! and the flag or field, and that nothing is left behind.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

/// The binary under test.
const BIN: &str = env!("CARGO_BIN_EXE_bronchosim");

/// A fresh, empty folder for one test.
fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("cli_audit_b")
        .join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch folder");
    dir
}

/// Runs the binary in `dir`; the output.
fn run_in(dir: &Path, args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .current_dir(dir)
        .output()
        .expect("the binary runs")
}

/// A pose inside the trachea of `air7` (and of any adult airway the tests load).
const POSE7: &str = "-8.7 -13.6 60 1 0 0 0";

/// `bronchosim render --airway AIRWAY --pose POSE [EXTRA...] --out OUT` in `dir`.
fn render_in(dir: &Path, airway: &str, pose: &str, extra: &[&str], out: &str) -> Output {
    let mut args = vec!["render", "--airway", airway, "--pose", pose];
    args.extend_from_slice(extra);
    args.extend_from_slice(&["--out", out]);
    run_in(dir, &args)
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Exit code 2 and a message containing every one of `needles`.
fn assert_bad_input(out: &Output, needles: &[&str]) {
    let err = stderr(out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    for n in needles {
        assert!(err.contains(n), "missing {n:?} in: {err}");
    }
}

/// `bronchosim grow --seed 7`, once per test process (the help's example airway).
fn air7() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let root = scratch("air7");
        let out = run_in(&root, &["grow", "--seed", "7", "--out", "p7"]);
        assert!(out.status.success(), "{}", stderr(&out));
        root.join("p7")
    })
}

/// The 4-frame 32×32 scenario of the audit, with `extra` appended.
fn tiny(extra: &str) -> String {
    format!(
        "schema = 1\n[scenario]\nname = \"tiny\"\nseed = 3\n[airway]\npreset = \"adult\"\n\
         host_points = 2000\n[camera]\npreset = \"bronchoscope\"\nwidth = 32\nheight = 32\n\
         [flight]\nkind = \"route\"\nroute = [\"Trachea\", \"RMB\"]\nstart_mm = 80.0\n\
         frames = 4\n[render]\nsubframes = 1\n[output]\nshard_chunk_frames = 1\n{extra}"
    )
}

fn fixture(name: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("onnx_fixtures")
        .join(name)
        .display()
        .to_string()
}

#[test]
fn a_model_that_is_nan_on_every_frame_is_refused_naming_it_and_writes_nothing() {
    let dir = scratch("nan_run");
    let model = fixture("nan_depth.onnx");
    let extra =
        format!("\n[cues.onnx_depth]\nmodel = {model:?}\ninput_width = 8\ninput_height = 8\n");
    std::fs::write(dir.join("nan.toml"), tiny(&extra)).expect("write");
    let out = run_in(&dir, &["run", "nan.toml", "--out", "rx"]);
    assert_bad_input(
        &out,
        &["cues.onnx_depth.model", "nan_depth.onnx", "all 4 frames"],
    );
    assert!(!dir.join("rx").exists(), "outputs left behind");
}

#[test]
fn a_model_that_is_nan_on_some_frames_fails_those_frames_and_the_run_goes_on() {
    // `nan_when_dark.onnx` is NaN on a frame sunk to black and finite otherwise; the
    // underexposure event covers frames 2 and 3 (t = 0.133 and 0.2 s at 15 frames/s).
    let dir = scratch("nan_some");
    let model = fixture("nan_when_dark.onnx");
    let extra = format!(
        "\n[cues.onnx_depth]\nmodel = {model:?}\ninput_width = 8\ninput_height = 8\n\
         [[artifacts]]\nkind = \"underexposure\"\nstart_s = 0.12\nduration_s = 0.13\n\
         intensity = 1.0\n"
    );
    let text = tiny(&extra).replace("frames = 4", "frames = 6");
    std::fs::write(dir.join("dark.toml"), text).expect("write");
    let out = run_in(&dir, &["run", "dark.toml", "--out", "rx"]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(0), "{err}");
    assert!(
        err.contains("2 with a cue error; first, frame 2: ") && err.contains("nan_when_dark.onnx"),
        "{err}"
    );
    let read = |p: &str| std::fs::read_to_string(dir.join(p)).expect(p);
    let metrics: serde_json::Value = serde_json::from_str(&read("rx/metrics.json")).expect("json");
    assert_eq!(metrics["cue_errors"], serde_json::json!(2), "{metrics}");
    assert!(
        metrics["failed_frames"].as_u64().is_some_and(|n| n >= 2),
        "{metrics}"
    );
    let first = metrics["first_cue_error"]
        .as_str()
        .expect("a first cue error");
    assert!(first.starts_with("frame 2: "), "{first}");
    // Every frame has an estimate: the failed ones hold the previous pose.
    let est = read("rx/est.tum");
    assert_eq!(
        est.lines().filter(|l| !l.starts_with('#')).count(),
        6,
        "{est}"
    );
}

#[test]
fn a_ply_without_faces_and_a_file_for_the_folder_are_bad_input() {
    let dir = scratch("nofaces");
    let airway = bronchosim::airway::Airway::load(air7()).expect("air7 loads");
    let mut mesh = airway.mesh().clone();
    mesh.triangles.clear();
    let bad = dir.join("nofaces");
    std::fs::create_dir_all(&bad).expect("folder");
    std::fs::copy(air7().join("airway.json"), bad.join("airway.json")).expect("copy");
    std::fs::write(
        bad.join("airway.ply"),
        bronchosim::airway::ply::encode(&mesh),
    )
    .expect("write");
    let out = render_in(&dir, "nofaces", POSE7, &[], "r1");
    assert_bad_input(&out, &["nofaces/airway.ply", "element face 0"]);
    assert!(!dir.join("r1").exists());
    // `[airway] path` naming a file: generate says it must be a folder, exit 2.
    std::fs::write(dir.join("afile"), "not a folder").expect("write");
    let text = tiny("").replace(
        "preset = \"adult\"\nhost_points = 2000\n",
        "path = \"afile\"\n",
    );
    std::fs::write(dir.join("afile.toml"), text).expect("write");
    let out = run_in(&dir, &["generate", "afile.toml", "--out", "g"]);
    assert_bad_input(&out, &["must be an airway folder", "afile"]);
    let out = run_in(&dir, &["scenarios", "check", "afile.toml"]);
    assert_bad_input(&out, &["airway.path", "must be an airway folder"]);
}

#[test]
fn camera_files_keep_the_scenario_limits_and_errors_name_file_and_flag() {
    let dir = scratch("camera");
    let p7 = air7().display().to_string();
    let good = bronchosim::camera::Camera::default_bronchoscope()
        .scaled(32, 32)
        .expect("valid");
    let cases = [
        ("cx.json", "cx", 1000.0),
        ("fx.json", "fx", 1e300),
        ("far.json", "far_mm", 1e30),
        ("fps.json", "fps", 1e9),
    ];
    for (file, field, value) in cases {
        let mut json: serde_json::Value =
            serde_json::from_str(&good.to_json_string()).expect("json");
        json[field] = serde_json::json!(value);
        std::fs::write(dir.join(file), json.to_string()).expect("write");
        let out = render_in(&dir, &p7, POSE7, &["--camera", file], "r");
        assert_bad_input(&out, &["--camera", &format!("`{field}`"), file]);
    }
    let out = render_in(&dir, &p7, POSE7, &["--camera", "nonexist.json"], "r");
    assert_bad_input(
        &out,
        &["--camera", "cannot read camera file", "nonexist.json"],
    );
    assert!(!dir.join("r").exists());
}

#[test]
fn duplicate_branch_names_and_bad_params_in_airway_json_are_refused() {
    let dir = scratch("airway_json");
    let text = std::fs::read_to_string(air7().join("airway.json")).expect("read");
    for (name, from, to, needles) in [
        (
            "dup",
            "\"name\":\"LMB\"",
            "\"name\":\"RMB\"",
            &["RMB", "the name of branch", "branches["][..],
        ),
        (
            "scale",
            "\"scale\": 1.0",
            "\"scale\": 99",
            &["params.scale", "0.6 to 1.3"][..],
        ),
    ] {
        assert!(text.contains(from), "{from}");
        let folder = dir.join(name);
        std::fs::create_dir_all(&folder).expect("folder");
        std::fs::write(folder.join("airway.json"), text.replacen(from, to, 1)).expect("write");
        std::fs::copy(air7().join("airway.ply"), folder.join("airway.ply")).expect("copy");
        let out = render_in(&dir, name, POSE7, &[], "r");
        let mut all = needles.to_vec();
        let file = format!("{name}/airway.json");
        all.push(&file);
        assert_bad_input(&out, &all);
    }
}

#[test]
fn run_flags_are_checked_and_named() {
    let dir = scratch("run_flags");
    std::fs::write(dir.join("tiny.toml"), tiny("")).expect("write");
    let out = run_in(
        &dir,
        &[
            "run",
            "tiny.toml",
            "--out",
            "rx",
            "--no-depth",
            "--no-landmarks",
            "--no-centerline",
        ],
    );
    assert_bad_input(&out, &["--no-depth --no-landmarks --no-centerline"]);
    let out = run_in(
        &dir,
        &["run", "tiny.toml", "--out", "rx", "--depth-output", "depth"],
    );
    assert_bad_input(&out, &["--depth-model"]);
    let out = run_in(
        &dir,
        &[
            "run",
            "tiny.toml",
            "--out",
            "rx",
            "--depth-model",
            "missing.onnx",
        ],
    );
    assert_bad_input(&out, &["--depth-model", "missing.onnx"]);
    assert!(!dir.join("rx").exists());
    // --depth-input sets the model's input size, as track's flag does.
    let model = fixture("nan_when_dark.onnx");
    let with_model = |extra: &[&str]| {
        let mut args = vec!["run", "tiny.toml", "--out", "rx", "--depth-model", &model];
        args.extend_from_slice(extra);
        run_in(&dir, &args)
    };
    let out = with_model(&[]);
    assert_bad_input(&out, &["--depth-model", "[1, 3, 8, 8]", "378"]);
    let out = with_model(&["--depth-input", "16x8"]);
    assert_bad_input(&out, &["--depth-model", "[1, 3, 8, 16]"]);
    let out = run_in(
        &dir,
        &["run", "tiny.toml", "--out", "rx", "--depth-input", "8x8"],
    );
    assert_bad_input(&out, &["--depth-model"]);
    assert!(!dir.join("rx").exists());
    let out = with_model(&["--depth-input", "8x8"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(dir.join("rx/metrics.json").is_file());
}

#[test]
fn a_pose_with_nan_says_which_value() {
    let dir = scratch("nan_pose");
    let p7 = air7().display().to_string();
    let out = render_in(&dir, &p7, "-8.7 -13.6 NaN 1 0 0 0", &[], "r");
    assert_bad_input(&out, &["--pose", "tz = NaN is not finite"]);
}

#[test]
fn grow_params_type_errors_give_line_column_and_range() {
    let dir = scratch("grow_params");
    std::fs::write(dir.join("p.toml"), "curvature = 0.05\nscale = \"big\"\n").expect("write");
    let out = run_in(&dir, &["grow", "--params", "p.toml", "--out", "g"]);
    assert_bad_input(
        &out,
        &["`scale`", "allowed 0.6 to 1.3", "line 2, column 9: p.toml"],
    );
    assert!(!dir.join("g").exists());
}

#[test]
fn the_render_help_example_renders() {
    let help = Command::new(BIN)
        .args(["render", "--help"])
        .output()
        .expect("help");
    let text = String::from_utf8_lossy(&help.stdout).into_owned();
    // The pose of the example line, as the help prints it.
    let example = text
        .split("--pose \"")
        .nth(1)
        .and_then(|rest| rest.split('"').next())
        .unwrap_or_else(|| panic!("no --pose example in: {text}"))
        .to_owned();
    let dir = scratch("help_example");
    let p7 = air7().display().to_string();
    let out = render_in(&dir, &p7, &example, &[], "frame");
    assert!(out.status.success(), "{example}: {}", stderr(&out));
    assert!(dir.join("frame/rgb.png").is_file());
}

#[test]
fn scenarios_check_takes_bundled_names_and_checks_the_files_named() {
    let dir = scratch("check");
    let out = run_in(&dir, &["scenarios", "check", "quickstart"]);
    assert!(out.status.success(), "{}", stderr(&out));
    std::fs::write(dir.join("tiny.toml"), tiny("")).expect("write");
    let out = run_in(&dir, &["scenarios", "check", "tiny.toml"]);
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success() && !text.trim_end().ends_with(':'),
        "{text}"
    );
    let missing = tiny("\n[cues.onnx_depth]\nmodel = \"models/none.onnx\"\n");
    std::fs::write(dir.join("m.toml"), missing).expect("write");
    let out = run_in(&dir, &["scenarios", "check", "m.toml"]);
    assert_bad_input(&out, &["cues.onnx_depth.model", "models/none.onnx"]);
    let text = tiny("").replace(
        "preset = \"adult\"\nhost_points = 2000\n",
        "path = \"nowhere\"\n",
    );
    std::fs::write(dir.join("a.toml"), text).expect("write");
    let out = run_in(&dir, &["scenarios", "check", "a.toml"]);
    assert_bad_input(&out, &["airway.path", "nowhere"]);
}

#[test]
fn render_sizes_follow_the_scenario_range() {
    let dir = scratch("sizes");
    let p7 = air7().display().to_string();
    let out = render_in(&dir, &p7, POSE7, &["--width", "8", "--height", "8"], "r");
    assert_bad_input(&out, &["--width", "16..=8192"]);
}

#[test]
fn track_refuses_a_nan_model_and_names_its_flags() {
    let dir = scratch("track");
    std::fs::write(dir.join("tiny.toml"), tiny("")).expect("write");
    let out = run_in(&dir, &["generate", "tiny.toml", "--out", "ds"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let poses = std::fs::read_to_string(dir.join("ds/poses.tum")).expect("poses");
    // The first line of poses.tum without its time, as the help's example takes it.
    let init: Vec<&str> = poses
        .lines()
        .next()
        .expect("a pose")
        .split_whitespace()
        .skip(1)
        .collect();
    let init = init.join(" ");
    let base = [
        "track",
        "--airway",
        "ds",
        "--frames",
        "ds/rgb",
        "--camera",
        "ds/camera.json",
        "--init",
        &init,
        "--no-overlays",
    ];
    let with = |extra: &[&str]| {
        let mut args = base.to_vec();
        args.extend_from_slice(extra);
        run_in(&dir, &args)
    };
    let nan = fixture("nan_depth.onnx");
    let out = with(&["--depth-model", &nan, "--depth-input", "8x8", "--out", "t1"]);
    assert_bad_input(&out, &["--depth-model", "nan_depth.onnx", "all 4 frames"]);
    assert!(!dir.join("t1").exists());
    let out = with(&[
        "--depth-model",
        "bundled:depth-inverse-square",
        "--landmark-model",
        "bundled:landmarks-clip",
        "--landmark-names",
        "bundled:landmarks-clip",
        "--landmark-clip-len",
        "0",
        "--out",
        "t2",
    ]);
    assert_bad_input(&out, &["--landmark-clip-len 0", "1..=256"]);
    let out = with(&[
        "--depth-model",
        "bundled:depth-inverse-square",
        "--out",
        "t3",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
}

#[test]
fn run_flies_the_patient_asked_for_as_generate_makes_it() {
    let dir = scratch("patients");
    let text = tiny("")
        .replace("seed = 3\n", "seed = 3\npatients = 2\n")
        .replace("frames = 4", "frames = 2");
    std::fs::write(dir.join("multi.toml"), text).expect("write");
    let generated = run_in(&dir, &["generate", "multi.toml", "--out", "gx"]);
    assert!(generated.status.success(), "{}", stderr(&generated));
    let read = |p: &str| std::fs::read_to_string(dir.join(p)).expect(p);
    for patient in ["0", "1"] {
        let out_dir = format!("r{patient}");
        let out = run_in(
            &dir,
            &["run", "multi.toml", "--patient", patient, "--out", &out_dir],
        );
        let err = stderr(&out);
        assert!(out.status.success(), "{err}");
        assert!(
            err.contains("2 patients") && err.contains(&format!("flying patient {patient}")),
            "{err}"
        );
        // The truth the tracker was scored against is the flight generate wrote.
        let truth = read(&format!("{out_dir}/gt.tum"));
        let poses = read(&format!("gx/patient_00{patient}/poses.tum"));
        let data = |text: &str| -> Vec<String> {
            text.lines()
                .filter(|l| !l.starts_with('#'))
                .map(str::to_owned)
                .collect()
        };
        assert_eq!(data(&truth).len(), 2, "{truth}");
        assert_eq!(data(&truth), data(&poses), "patient {patient}");
        let metrics: serde_json::Value =
            serde_json::from_str(&read(&format!("{out_dir}/metrics.json"))).expect("json");
        assert_eq!(
            metrics["patient"],
            serde_json::json!(patient.parse::<u64>().expect("a digit"))
        );
    }
    assert_ne!(
        read("r0/gt.tum"),
        read("r1/gt.tum"),
        "two patients, two airways"
    );
    let out = run_in(
        &dir,
        &["run", "multi.toml", "--patient", "2", "--out", "r2"],
    );
    assert_bad_input(
        &out,
        &[
            "--patient 2: the scenario `tiny` has 2 patient(s)",
            "allowed: 0 to 1",
        ],
    );
    assert!(!dir.join("r2").exists(), "nothing is left behind");
}
