//! End-to-end checks of `contact-sheet`, `merge`, `bench --merge` and `eval` on bad input: the
//! binary must exit 2 with a message naming the file or flag, and leave nothing half-written.
//! Each test reproduces a problem an audit found in an earlier build.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use bronchosim_scenarios::bench::{BenchFile, CaseResult, MethodResult, Pooled, builtin};

/// A valid 4-frame 32×32 scenario, one frame per shard chunk.
const TINY: &str = r#"schema = 1
[scenario]
name = "tiny"
seed = 3
[airway]
preset = "adult"
host_points = 2000
[camera]
preset = "bronchoscope"
width = 32
height = 32
[flight]
kind = "route"
route = ["Trachea", "RMB"]
start_mm = 80.0
frames = 4
[render]
subframes = 1
[output]
shard_chunk_frames = 1
"#;

/// A fresh, empty folder for one test.
fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("cli_audit_a")
        .join(name);
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).expect("scratch folder");
    dir
}

/// Runs the binary in `dir`.
fn run(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_bronchosim"))
        .args(args)
        .current_dir(dir)
        .output()
        .expect("the binary runs")
}

/// Asserts `out` exited 2 with every one of `needles` in its stderr, and no panic.
fn assert_bad_input(out: &Output, needles: &[&str]) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "stderr: {err}");
    assert!(!err.contains("panicked"), "{err}");
    for n in needles {
        assert!(err.contains(n), "`{n}` not in: {err}");
    }
}

fn copy_tree(from: &Path, to: &Path) {
    fs::create_dir_all(to).expect("create");
    for entry in fs::read_dir(from).expect("list") {
        let entry = entry.expect("entry");
        let target = to.join(entry.file_name());
        if entry.path().is_dir() {
            copy_tree(&entry.path(), &target);
        } else {
            fs::copy(entry.path(), &target).expect("copy");
        }
    }
}

/// The tiny dataset (`ds`) and its shards 0/2 and 1/2 (`s0`, `s1`), generated once per run.
fn fixtures() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = scratch("fixtures");
        fs::write(dir.join("tiny.toml"), TINY).expect("scenario");
        for (out, shard) in [("ds", None), ("s0", Some("0/2")), ("s1", Some("1/2"))] {
            let mut args = vec!["generate", "tiny.toml", "--out", out];
            if let Some(s) = shard {
                args.extend(["--shard", s]);
            }
            let o = run(&dir, &args);
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        }
        dir
    })
}

/// A copy of fixture `name` in `into`.
fn copy_fixture(name: &str, into: &Path) -> PathBuf {
    let to = into.join(name);
    copy_tree(&fixtures().join(name), &to);
    to
}

#[test]
fn contact_sheet_refuses_an_out_inside_the_dataset() {
    let dir = scratch("cs_inside");
    copy_fixture("ds", &dir);
    let frame = fs::read(dir.join("ds/rgb/000000.png")).expect("frame");
    let out = run(&dir, &["contact-sheet", "ds", "--out", "ds/rgb/000000.png"]);
    assert_bad_input(
        &out,
        &["--out ds/rgb/000000.png", "inside the dataset folder"],
    );
    assert_eq!(
        fs::read(dir.join("ds/rgb/000000.png")).expect("frame"),
        frame
    );
    let out = run(&dir, &["contact-sheet", "ds", "--out", "ds/sheet.png"]);
    assert_bad_input(&out, &["inside the dataset folder"]);
    assert!(!dir.join("ds/sheet.png").exists());
    // The default lands beside the dataset, and nothing else is left there.
    let out = run(&dir, &["contact-sheet", "ds"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut names: Vec<String> = fs::read_dir(&dir)
        .expect("list")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["ds", "ds-contact-sheet.png"]);
}

#[test]
fn contact_sheet_names_a_frame_of_another_size() {
    let dir = scratch("cs_size");
    copy_fixture("ds", &dir);
    // A 64×64 PNG in place of frame 3 (the last one, drawn with --columns 4).
    let big = bronchosim::images::encode_rgb_png(&vec![0_u8; 64 * 64 * 3], 64, 64).expect("png");
    fs::write(dir.join("ds/rgb/000003.png"), big).expect("write");
    let out = run(
        &dir,
        &["contact-sheet", "ds", "--columns", "4", "--out", "x.png"],
    );
    assert_bad_input(
        &out,
        &[
            "frames of different sizes",
            "64×64",
            "32×32",
            "ds/rgb/000003.png",
        ],
    );
    assert!(!dir.join("x.png").exists());
}

#[test]
fn contact_sheet_out_that_cannot_be_written_is_bad_input() {
    let dir = scratch("cs_out");
    copy_fixture("ds", &dir);
    fs::create_dir(dir.join("emptyd")).expect("folder");
    for (out, why) in [
        ("nonexistdir/x.png", "folder nonexistdir does not exist"),
        ("emptyd", "is a folder"),
        ("sheet.jpg", "does not end in .png"),
        ("ds/manifest.json", "does not end in .png"),
    ] {
        let o = run(&dir, &["contact-sheet", "ds", "--out", out]);
        assert_bad_input(&o, &[&format!("--out {out}"), why, "allowed a .png path"]);
    }
    assert!(!dir.join("nonexistdir").exists());
    assert_eq!(fs::read_dir(dir.join("emptyd")).expect("list").count(), 0);
}

#[test]
fn contact_sheet_of_a_dataset_missing_a_channel_names_the_file() {
    let dir = scratch("cs_missing");
    copy_fixture("ds", &dir);
    fs::remove_dir_all(dir.join("ds/depth")).expect("remove depth");
    let out = run(&dir, &["contact-sheet", "ds", "--out", "x.png"]);
    assert_bad_input(&out, &["frame file is missing", "ds/depth/000000.exr"]);
    assert!(!dir.join("x.png").exists());
}

#[test]
fn contact_sheet_of_a_shard_says_merge_first() {
    let dir = scratch("cs_shard");
    copy_fixture("s0", &dir);
    let out = run(&dir, &["contact-sheet", "s0", "--out", "x.png"]);
    assert_bad_input(
        &out,
        &["shard 0/2", "of 2 shards", "bronchosim merge", "s0"],
    );
}

#[test]
fn merge_of_a_folder_without_a_manifest_is_bad_input() {
    let dir = scratch("merge_nonshard");
    copy_fixture("s0", &dir);
    fs::create_dir(dir.join("emptyd")).expect("folder");
    for (other, why) in [
        ("nonexist", "not a dataset shard: nonexist (no such folder)"),
        ("emptyd", "not a dataset shard: emptyd (no manifest.json)"),
    ] {
        let out = run(&dir, &["merge", "s0", other, "--out", "mx"]);
        assert_bad_input(&out, &[why]);
        assert!(!dir.join("mx").exists());
    }
}

/// A fake bench shard `k` of 2 of the first two cases of suite `ci` (one case each), with its
/// case folder unless `without_case`.
fn bench_shard(dir: &Path, k: usize, without_case: bool) -> PathBuf {
    let mut suite = builtin("ci").expect("suite ci");
    suite.cases.truncate(2);
    // No pooled bounds: the fake figures are not meant to pass them.
    suite.expect.clear();
    let spec = &suite.cases[k];
    let methods = spec
        .methods
        .iter()
        .map(|&method| MethodResult {
            method,
            all: Pooled::of(&[1.0, 2.0, 7.0], |_| true),
            filtered: Pooled::of(&[1.0, 2.0], |_| true),
            recovery_frames: Vec::new(),
            reinit_count: 0,
            failed_frames: 0,
            ms_total: 3.0,
            ms_median: 1.0,
            missed: Vec::new(),
        })
        .collect();
    let case = CaseResult {
        id: spec.id().to_owned(),
        index: k,
        scenario: spec.scenario.clone(),
        frames: 3,
        degraded_frames: 1,
        depth_absrel: None,
        landmark_f1: None,
        methods,
    };
    let shard = dir.join(format!("bf{k}"));
    if !without_case {
        fs::create_dir_all(shard.join("cases").join(&case.id)).expect("case folder");
        fs::write(shard.join("cases").join(&case.id).join("note.txt"), "x").expect("write");
    }
    let file = BenchFile {
        schema: bronchosim_scenarios::bench::BENCH_SCHEMA,
        bronchosim_version: env!("CARGO_PKG_VERSION").to_owned(),
        suite,
        shard: Some(format!("{k}/2")),
        cases: vec![case],
    };
    fs::create_dir_all(&shard).expect("shard folder");
    fs::write(
        shard.join("bench.json"),
        serde_json::to_string_pretty(&file).expect("json"),
    )
    .expect("write");
    shard
}

#[test]
fn bench_merge_with_a_missing_case_folder_names_it_and_leaves_nothing() {
    let dir = scratch("bench_missing_case");
    bench_shard(&dir, 0, false);
    bench_shard(&dir, 1, true);
    let out = run(&dir, &["bench", "--merge", "bf0", "bf1", "--out", "bm"]);
    assert_bad_input(&out, &["shard bf1", "lists case", "bf1/cases/"]);
    let mut names: Vec<String> = fs::read_dir(&dir)
        .expect("list")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["bf0", "bf1"]);
}

#[test]
fn bench_merge_of_a_folder_that_is_not_a_bench_shard_is_bad_input() {
    let dir = scratch("bench_not_shard");
    bench_shard(&dir, 0, false);
    copy_fixture("s0", &dir);
    let out = run(
        &dir,
        &["bench", "--merge", "bf0", "nonexist", "--out", "bm"],
    );
    assert_bad_input(&out, &["not a bench shard: nonexist (no such folder)"]);
    let out = run(&dir, &["bench", "--merge", "bf0", "s0", "--out", "bm"]);
    assert_bad_input(
        &out,
        &["not a bench shard: s0 (no bench.json", "bronchosim merge"],
    );
    assert!(!dir.join("bm").exists());
}

#[test]
fn bench_merge_honours_force_and_refuses_suite() {
    let dir = scratch("bench_force");
    bench_shard(&dir, 0, false);
    bench_shard(&dir, 1, false);
    fs::create_dir_all(dir.join("bm/cases/stale")).expect("stale case");
    fs::write(dir.join("bm/keep.txt"), "mine").expect("write");
    let out = run(&dir, &["bench", "--merge", "bf0", "bf1", "--out", "bm"]);
    assert_bad_input(&out, &["output folder is not empty", "--force"]);
    let out = run(
        &dir,
        &["bench", "--merge", "bf0", "bf1", "--out", "bm", "--force"],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(dir.join("bm/bench.json").is_file());
    assert!(dir.join("bm/keep.txt").is_file());
    assert!(!dir.join("bm/cases/stale").exists());
    let out = run(
        &dir,
        &[
            "bench", "--merge", "bf0", "bf1", "--out", "bm2", "--suite", "paper10",
        ],
    );
    assert_bad_input(&out, &["--suite"]);
    assert!(!dir.join("bm2").exists());
    let help = run(&dir, &["bench", "--help"]);
    // Whitespace collapsed: clap wraps the help to the terminal's width.
    let text = String::from_utf8_lossy(&help.stdout)
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ");
    assert!(
        text.contains("bronchosim bench --suite NAME --out DIR"),
        "{text}"
    );
    assert!(
        text.contains("Required unless --list or --merge is given"),
        "{text}"
    );
    // No hidden staging folder is left beside the output.
    let hidden = fs::read_dir(&dir)
        .expect("list")
        .filter(|e| {
            e.as_ref()
                .is_ok_and(|e| e.file_name().to_string_lossy().starts_with('.'))
        })
        .count();
    assert_eq!(hidden, 0);
}

const GT: &str = "0 0 0 0 0 0 0 1\n0.066667 1 0 0 0 0 0 1\n0.133333 2 0 0 0 0 0 1\n";

#[test]
fn eval_rejects_repeated_stamps_on_either_side() {
    let dir = scratch("eval_dup");
    fs::write(dir.join("gt.tum"), GT).expect("write");
    fs::write(
        dir.join("dup.tum"),
        "0 0 0 0 0 0 0 1\n0 1 2 3 0 0 0 1\n0.133333 2 0 0 0 0 0 1\n",
    )
    .expect("write");
    let out = run(&dir, &["eval", "--gt", "dup.tum", "--est", "gt.tum"]);
    assert_bad_input(
        &out,
        &["--gt dup.tum, line 2: ", "t = 0 s does not come after"],
    );
    assert_names_file_once(&out, "dup.tum");
    let out = run(&dir, &["eval", "--gt", "gt.tum", "--est", "dup.tum"]);
    assert_bad_input(&out, &["--est dup.tum, line 2: ", "increase strictly"]);
    assert_names_file_once(&out, "dup.tum");
}

#[test]
fn eval_names_a_missing_file_once() {
    let dir = scratch("eval_missing");
    fs::write(dir.join("gt.tum"), GT).expect("write");
    let out = run(&dir, &["eval", "--gt", "gt.tum", "--est", "gone.tum"]);
    assert_bad_input(&out, &["--est gone.tum: "]);
    assert_names_file_once(&out, "gone.tum");
}

/// The flag names the file; the message does not repeat it.
fn assert_names_file_once(out: &Output, file: &str) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.matches(file).count(), 1, "{err}");
}

#[test]
fn eval_names_the_bad_value_and_why() {
    let dir = scratch("eval_values");
    fs::write(dir.join("gt.tum"), GT).expect("write");
    for (text, why) in [
        (
            "0 0 0 0 0 0 0 2\n",
            "has norm 2: allowed a unit quaternion, norm within 0.01 of 1",
        ),
        ("0 nan 0 0 0 0 0 1\n", "tx = nan is not finite"),
        ("0 0 0 inf 0 0 0 1\n", "tz = inf is not finite"),
    ] {
        fs::write(dir.join("est.tum"), text).expect("write");
        let out = run(&dir, &["eval", "--gt", "gt.tum", "--est", "est.tum"]);
        assert_bad_input(&out, &["--est est.tum, line 1: ", why]);
        assert_names_file_once(&out, "est.tum");
    }
}
