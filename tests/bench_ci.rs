//! The closed-loop bench as CI runs it: suite `ci` with its committed bounds, every figure
//! compared with the goldens, the outputs a reviewer opens, and shard + merge = unsharded.
//!
//! Runs are deterministic, so the goldens are exact: a change that moves a figure must update
//! `tests/goldens/bench-ci.json` on purpose. Regenerate it with
//! `BRONCHOSIM_BLESS=1 cargo test -p bronchosim-tests --test tests bench_ci` and review the diff.

use std::path::Path;

use bronchosim::dataset::Shard;
use bronchosim_scenarios::bench::{BenchFile, BenchOptions, Suite, builtin, merge, run_suite};
use serde_json::{Value, json};

const GOLDENS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/goldens/bench-ci.json");

/// The figures a golden pins per case and method.
fn figures(file: &BenchFile) -> Value {
    let cases: Vec<Value> = file
        .cases
        .iter()
        .map(|c| {
            json!({
                "case": c.id,
                "frames": c.frames,
                "degraded_frames": c.degraded_frames,
                "depth_absrel": c.depth_absrel,
                "landmark_f1": c.landmark_f1,
                "methods": c.methods.iter().map(|m| json!({
                    "method": m.method,
                    "sr5": m.all.sr5(),
                    "sr10": m.all.sr10(),
                    "ate_mean_mm": m.all.mean_mm(),
                    "filtered_sr5": m.filtered.sr5(),
                    "reinit_count": m.reinit_count,
                    "failed_frames": m.failed_frames,
                    "recovery_frames": m.recovery_frames,
                })).collect::<Vec<_>>(),
            })
        })
        .collect();
    json!({ "suite": file.suite.name, "regenerate": REGENERATE, "cases": cases })
}

/// Written into the goldens so that whoever opens them knows how they were made.
const REGENERATE: &str = "BRONCHOSIM_BLESS=1 cargo test -p bronchosim-tests --test tests bench_ci (then review the diff)";

fn options() -> BenchOptions {
    BenchOptions {
        shard: Shard::WHOLE,
        force: false,
    }
}

#[test]
fn suite_ci_meets_its_bounds_and_matches_the_goldens() {
    let suite = builtin("ci").expect("suite ci");
    let root = tempfile::tempdir().expect("tempdir");
    let out = root.path().join("ci");
    let summary = run_suite(&suite, &out, &options(), &|_| {}).expect("suite runs");
    let misses: Vec<String> = summary
        .missed
        .iter()
        .map(|(place, m)| format!("{place}: {} {} got {}", m.field, m.bound, m.observed))
        .collect();
    assert!(misses.is_empty(), "bounds missed: {misses:#?}");

    let got = figures(&summary.file);
    if std::env::var_os("BRONCHOSIM_BLESS").is_some() {
        let text = serde_json::to_string_pretty(&got).expect("json") + "\n";
        std::fs::write(GOLDENS, text).expect("write goldens");
    }
    let want: Value = serde_json::from_str(
        &std::fs::read_to_string(GOLDENS).expect("goldens committed (see the module docs)"),
    )
    .expect("goldens parse");
    assert_eq!(
        got, want,
        "suite ci moved; if on purpose, regenerate the goldens (module docs)"
    );

    for file in [
        "bench.json",
        "table.md",
        "table.json",
        "report.html",
        "junit.xml",
        "success.png",
    ] {
        assert!(out.join(file).is_file(), "{file} written");
    }
    for case in &summary.file.cases {
        let dir = out.join("cases").join(&case.id);
        for m in &case.methods {
            for f in ["gt.tum", "est.tum", "errors.csv", "metrics.json"] {
                assert!(
                    dir.join(m.method.name()).join(f).is_file(),
                    "{}/{f}",
                    m.method
                );
            }
        }
        for f in ["errors.png", "success.png", "scenario.toml"] {
            assert!(dir.join(f).is_file(), "{}/{f}", case.id);
        }
    }
    let html = std::fs::read_to_string(out.join("report.html")).expect("report");
    assert!(html.contains("Table 2: ablation") && html.contains("cases/quickstart/errors.png"));
    let junit = std::fs::read_to_string(out.join("junit.xml")).expect("junit");
    let cases_methods: usize = summary.file.cases.iter().map(|c| c.methods.len()).sum();
    assert_eq!(junit.matches("<testcase ").count(), cases_methods);
    assert!(junit.contains("failures=\"0\""), "{junit}");
}

/// Two short cases: enough to shard, quick to fly.
fn tiny_suite(extra: &str) -> Suite {
    let text = format!(
        r#"name = "tiny"
[[case]]
id = "a"
scenario = "clean-rul"
frames = 12
methods = ["pansv2", "no-reinit"]
{extra}
[[case]]
id = "b"
scenario = "clean-rml"
seed = 12
frames = 12
methods = ["pansv2"]
"#
    );
    Suite::from_str(&text, "tiny.toml").expect("tiny suite")
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn shards_merge_into_the_unsharded_bench_and_misses_are_named() {
    let suite = tiny_suite("");
    let root = tempfile::tempdir().expect("tempdir");
    let whole = root.path().join("whole");
    run_suite(&suite, &whole, &options(), &|_| {}).expect("whole");
    let mut dirs = Vec::new();
    for i in 0..2 {
        let dir = root.path().join(format!("s{i}"));
        let opts = BenchOptions {
            shard: Shard { index: i, count: 2 },
            force: false,
        };
        let s = run_suite(&suite, &dir, &opts, &|_| {}).expect("shard");
        assert_eq!(s.file.cases.len(), 1);
        dirs.push(dir);
    }
    // One shard alone is not a whole.
    assert!(merge(&dirs[..1], &root.path().join("m1")).is_err());
    let merged = root.path().join("merged");
    merge(&dirs, &merged).expect("merge");
    // Every figure but the timings is the same; the per-method files are byte-identical.
    let strip = |v: &mut Value| {
        for m in v["methods"].as_array_mut().expect("methods") {
            m["ms_per_frame_mean"] = Value::Null;
        }
        for c in v["cases"].as_array_mut().expect("cases") {
            for m in c["methods"].as_array_mut().expect("methods") {
                m["ms_per_frame_median"] = Value::Null;
            }
        }
    };
    let mut a: Value = serde_json::from_str(&read(&whole.join("table.json"))).expect("json");
    let mut b: Value = serde_json::from_str(&read(&merged.join("table.json"))).expect("json");
    strip(&mut a);
    strip(&mut b);
    assert_eq!(a, b);
    for f in [
        "cases/a/pansv2/est.tum",
        "cases/a/no-reinit/errors.csv",
        "cases/b/pansv2/gt.tum",
    ] {
        assert_eq!(read(&whole.join(f)), read(&merged.join(f)), "{f}");
    }
    // Merging into a non-empty folder or the same shard twice is refused.
    assert!(merge(&dirs, &merged).is_err());
    assert!(merge(&[dirs[0].clone(), dirs[0].clone()], &root.path().join("m2")).is_err());

    // A bound that cannot be met names the case, the method and the metric, also in junit.xml.
    let strict = tiny_suite("[case.expect.pansv2]\nate_mean_max_mm = 0.0001\n");
    let out = root.path().join("strict");
    let s = run_suite(&strict, &out, &options(), &|_| {}).expect("runs");
    assert_eq!(s.missed.len(), 1, "{:?}", s.missed);
    assert_eq!(s.missed[0].0, "a/pansv2");
    assert_eq!(s.missed[0].1.field, "ate_mean_max_mm");
    let junit = read(&out.join("junit.xml"));
    assert!(junit.contains("failures=\"1\"") && junit.contains("a/pansv2: expect.ate_mean_max_mm"));
}
