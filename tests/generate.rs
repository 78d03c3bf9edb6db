//! The training-set generator end to end: determinism at any thread count, shard + merge equals
//! the unsharded run, resume after a kill, refusals, and what the frames say.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use bronchosim::dataset::{FrameRecord, Manifest, PARTIAL_DIR, Shard, contact_sheet, merge};
use bronchosim_scenarios::Scenario;
use bronchosim_scenarios::generate::{GenerateOptions, generate};
use bronchosim_scenarios::render::SubframeSource;

use crate::fixtures::{bubble_window, files, generation_scenario};

fn scenario(frames: u32) -> Scenario {
    bronchosim_scenarios::from_str(&generation_scenario(frames), "fixture.toml").expect("fixture")
}

fn run(scenario: &Scenario, out: &Path, options: &GenerateOptions) -> Manifest {
    generate(scenario, out, options, &|_| {})
        .expect("generate")
        .manifest
}

fn in_pool<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("pool")
        .install(f)
}

#[test]
fn same_seed_same_bytes_at_one_and_two_threads() {
    let s = scenario(12);
    let root = tempfile::tempdir().expect("tempdir");
    let a = root.path().join("a");
    let b = root.path().join("b");
    let ma = in_pool(1, || run(&s, &a, &GenerateOptions::default()));
    let mb = in_pool(2, || run(&s, &b, &GenerateOptions::default()));
    assert_eq!(ma, mb);
    assert_eq!(files(&a), files(&b));
    ma.verify(&a).expect("manifest matches the files");
    assert!(!a.join(PARTIAL_DIR).exists(), "resume state left behind");
    // Every layout entry is there.
    for name in [
        "airway.glb",
        "airway.json",
        "airway.ply",
        "camera.json",
        "poses.tum",
        "frames.jsonl",
        "rgb/000011.png",
        "clean/000000.png",
        "depth/000000.exr",
        "normals/000000.exr",
        "ids/000000.png",
        "masks/000000.png",
    ] {
        assert!(a.join(name).is_file(), "{name} missing");
    }
    assert_eq!(ma.frames, vec![Some(12)]);
}

#[test]
fn shards_merge_into_the_unsharded_files() {
    let s = scenario(12);
    let root = tempfile::tempdir().expect("tempdir");
    let whole = root.path().join("whole");
    run(&s, &whole, &GenerateOptions::default());
    let shards: Vec<_> = (0..3)
        .map(|i| {
            let dir = root.path().join(format!("shard{i}"));
            let options = GenerateOptions {
                shard: Shard { index: i, count: 3 },
                ..GenerateOptions::default()
            };
            let m = run(&s, &dir, &options);
            assert_eq!(m.shard, Some(Shard { index: i, count: 3 }));
            dir
        })
        .collect();
    // Chunks of 5 frames: shard 0 holds 0–4 and 15–, shard 1 holds 5–9, shard 2 holds 10–11.
    assert!(shards[1].join("rgb/000005.png").is_file());
    assert!(!shards[1].join("rgb/000000.png").exists());
    let merged = root.path().join("merged");
    merge(&shards, &merged).expect("merge");
    assert_eq!(files(&whole), files(&merged));
}

#[test]
fn refuses_a_non_empty_folder_and_bad_routes_write_nothing() {
    let s = scenario(6);
    let root = tempfile::tempdir().expect("tempdir");
    let out = root.path().join("out");
    std::fs::create_dir_all(&out).expect("mkdir");
    std::fs::write(out.join("notes.txt"), b"mine").expect("write");
    let err = generate(&s, &out, &GenerateOptions::default(), &|_| {}).expect_err("non-empty");
    assert!(err.is_bad_input(), "{err}");
    assert!(err.to_string().contains("--force"), "{err}");
    // --force replaces dataset files and leaves other files alone.
    let forced = GenerateOptions {
        force: true,
        ..GenerateOptions::default()
    };
    generate(&s, &out, &forced, &|_| {}).expect("forced");
    assert_eq!(std::fs::read(out.join("notes.txt")).expect("kept"), b"mine");

    let text = generation_scenario(6).replace(
        r#"["Trachea", "RMB", "RIB"]"#,
        r#"["Trachea", "LMB", "RIB"]"#,
    );
    let bad = bronchosim_scenarios::from_str(&text, "bad.toml").expect("names are valid");
    let fresh = root.path().join("fresh");
    let err = generate(&bad, &fresh, &GenerateOptions::default(), &|_| {}).expect_err("route");
    assert!(err.is_bad_input(), "{err}");
    assert!(!fresh.exists(), "a bad route left {fresh:?} behind");
}

#[test]
fn frames_follow_the_route_and_artifacts_mark_their_frames() {
    let s = scenario(24);
    let root = tempfile::tempdir().expect("tempdir");
    let out = root.path().join("out");
    run(&s, &out, &GenerateOptions::default());
    let records: Vec<FrameRecord> = std::fs::read_to_string(out.join("frames.jsonl"))
        .expect("frames.jsonl")
        .lines()
        .map(|l| serde_json::from_str(l).expect("record"))
        .collect();
    assert_eq!(records.len(), 24);
    // The branch-level location passes through the route in order (no going back).
    let order = ["Trachea", "RMB", "RIB"];
    let mut at = 0;
    for r in &records {
        let name = r.branch.as_deref().expect("a named branch on this route");
        let k = order.iter().position(|n| *n == name).expect("on the route");
        assert!(k >= at, "went back from {} to {name}", order[at]);
        at = k;
    }
    assert!(at >= 1, "the flight never left the trachea");
    for r in &records {
        let t = r.t;
        let has = |k: &str| r.artifacts.iter().any(|a| a == k);
        // The same arithmetic as the schedule: active on [start, start + duration).
        let (start, len) = bubble_window(24);
        let bubbles = (start..start + len).contains(&t);
        assert_eq!(has("bubbles"), bubbles, "frame {} at {t}", r.index);
        assert_eq!(has("noise"), t < 0.9 * 1.6, "frame {}", r.index);
    }
    // Masks carry the bubble bit exactly on bubble frames.
    for r in &records {
        let mask = image::open(out.join(format!("masks/{:06}.png", r.index)))
            .expect("mask")
            .into_luma16();
        let bubble_px = mask.pixels().filter(|p| p.0[0] & 1 != 0).count();
        let expect = r.artifacts.iter().any(|a| a == "bubbles");
        assert_eq!(bubble_px > 0, expect, "frame {}", r.index);
    }
    let sheet = contact_sheet(&out, 24, 6).expect("contact sheet");
    assert_eq!(sheet.width(), 6 * 64 + 5 * 2);
    assert_eq!(sheet.height(), 4 * 64 + 3 * 2);
}

#[test]
fn an_odd_exposure_takes_the_clean_frame_as_its_middle_sub_frame() {
    use bronchosim::render::Channels;
    use bronchosim_scenarios::render::Backend;
    use bronchosim_scenarios::simulate::{PatientWorld, Renderer, accumulate_exposure};

    let s = scenario(12);
    let world = PatientWorld::build(&s, 0, Path::new(".")).expect("world");
    let (renderer, _, _) = Renderer::new(Backend::Cpu, &world).expect("renderer");
    let index = 5;
    let pose = world
        .flight
        .sample(world.flight.frame_time_s(index))
        .world_from_camera;
    for (subframes, middle) in [(3, Some(1)), (5, Some(2)), (4, None)] {
        let subposes = world.subframe_poses(index, s.render.shutter_s, subframes);
        assert_eq!(subposes.len(), subframes as usize);
        assert_eq!(subposes.iter().position(|p| *p == pose), middle);
        let clean = renderer
            .render(&world, &[pose], Channels::ALL)
            .expect("clean")
            .remove(0);
        let got = accumulate_exposure(
            &world,
            &renderer,
            &clean,
            &pose,
            &subposes,
            SubframeSource::Render,
        )
        .expect("blur");
        // Every sub-frame rendered, the middle one too.
        let all: Vec<Vec<u8>> = renderer
            .render(&world, &subposes, Channels::ALL)
            .expect("sub-frames")
            .iter()
            .map(|f| f.rgb.iter().flatten().copied().collect())
            .collect();
        let views: Vec<&[u8]> = all.iter().map(Vec::as_slice).collect();
        let want = bronchosim::artifacts::accumulate_subframes(&views, clean.width, clean.height);
        assert_eq!(got, want, "{subframes} sub-frames");
        // The camera moves during the exposure: the blur is not the sharp frame.
        let sharp: Vec<u8> = clean.rgb.iter().flatten().copied().collect();
        assert_ne!(got, sharp, "{subframes} sub-frames");
    }
}

/// The two ways of making sub-frames give the same dataset but for the blurred colour: the
/// clean frames, depth, normals, ids, blur lengths and degraded flags are byte for byte the
/// same, and the delivered frames differ by little.
#[test]
fn warped_and_rendered_sub_frames_differ_only_in_the_blurred_colour() {
    let warp = scenario(12);
    assert_eq!(
        warp.render.subframe_source,
        SubframeSource::Warp,
        "the default"
    );
    let text = generation_scenario(12).replace(
        "subframes = 3\n",
        "subframes = 3\nsubframe_source = \"render\"\n",
    );
    let render = bronchosim_scenarios::from_str(&text, "fixture.toml").expect("fixture");
    assert_eq!(render.render.subframe_source, SubframeSource::Render);
    let root = tempfile::tempdir().expect("tempdir");
    let (a, b) = (root.path().join("warp"), root.path().join("render"));
    run(&warp, &a, &GenerateOptions::default());
    run(&render, &b, &GenerateOptions::default());
    let (fa, fb) = (files(&a), files(&b));
    assert_eq!(fa.len(), fb.len());
    let mut worst_mean = 0.0f64;
    for ((name, x), (other, y)) in fa.iter().zip(&fb) {
        assert_eq!(name, other);
        if name.starts_with("rgb/") {
            let decode = |bytes: &[u8]| {
                image::load_from_memory(bytes)
                    .expect("png")
                    .into_rgb8()
                    .into_raw()
            };
            let (x, y) = (decode(x), decode(y));
            let mean = x
                .iter()
                .zip(&y)
                .map(|(p, q)| f64::from(p.abs_diff(*q)))
                .sum::<f64>()
                / x.len() as f64;
            worst_mean = worst_mean.max(mean);
        } else if ["clean/", "depth/", "normals/", "ids/"]
            .iter()
            .any(|dir| name.starts_with(dir))
        {
            assert!(x == y, "{name} differs");
        }
    }
    // Measured 1.27/255 on the worst frame (the full-interval motion blur at 64×64).
    assert!(
        worst_mean < 2.0,
        "a frame's colour differs by {worst_mean:.2}/255 on average"
    );
    let records = |dir: &Path| -> Vec<(f32, bool)> {
        std::fs::read_to_string(dir.join("frames.jsonl"))
            .expect("frames.jsonl")
            .lines()
            .map(|l| {
                let r: FrameRecord = serde_json::from_str(l).expect("record");
                (r.blur_px, r.degraded)
            })
            .collect()
    };
    assert_eq!(records(&a), records(&b));
}

/// Set by the parent test to make this test binary's child run the job it will kill.
const CHILD_ENV: &str = "BRONCHOSIM_TEST_GENERATE_CHILD";

#[test]
fn child_generate_job() {
    // Only does anything when started by `resume_after_a_kill_gives_the_same_bytes`.
    let Ok(out) = std::env::var(CHILD_ENV) else {
        return;
    };
    let s = scenario(40);
    in_pool(1, || run(&s, Path::new(&out), &GenerateOptions::default()));
}

#[test]
fn resume_after_a_kill_gives_the_same_bytes() {
    let root = tempfile::tempdir().expect("tempdir");
    let killed = root.path().join("killed");
    let mut child = Command::new(std::env::current_exe().expect("test binary"))
        .args(["--exact", "generate::child_generate_job", "--nocapture"])
        .env(CHILD_ENV, &killed)
        .spawn()
        .expect("spawn child");
    // Kill it once a few frames are written.
    let records = killed.join(PARTIAL_DIR).join("records").join("000");
    let started = Instant::now();
    loop {
        let n = std::fs::read_dir(&records).map_or(0, Iterator::count);
        if n >= 6 || started.elapsed() > Duration::from_secs(120) {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().expect("kill");
    let _ = child.wait();
    assert!(
        !killed.join("manifest.json").exists(),
        "the child finished before it was killed; make the job longer"
    );
    // Damage three finished frames the way disks and people do: a frame file cut short, a frame
    // file removed, a record cut short. Resume must make those frames again, not vouch for them.
    let mut done: Vec<String> = std::fs::read_dir(&records)
        .expect("records")
        .filter_map(Result::ok)
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".json"))
        .collect();
    done.sort();
    assert!(
        done.len() >= 6,
        "only {} frames before the kill",
        done.len()
    );
    let index = |name: &str| name.trim_end_matches(".json").to_owned();
    let rgb = killed.join(format!("rgb/{}.png", index(&done[0])));
    let bytes = std::fs::read(&rgb).expect("rgb");
    std::fs::write(&rgb, &bytes[..30]).expect("truncate rgb");
    std::fs::remove_file(killed.join(format!("clean/{}.png", index(&done[1])))).expect("rm clean");
    let record = records.join(&done[2]);
    let text = std::fs::read(&record).expect("record");
    std::fs::write(&record, &text[..text.len() / 2]).expect("truncate record");

    let s = scenario(40);
    let resume = GenerateOptions {
        resume: true,
        ..GenerateOptions::default()
    };
    let summary = generate(&s, &killed, &resume, &|_| {}).expect("resume");
    assert!(summary.resumed_frames >= 3, "{}", summary.resumed_frames);
    assert!(
        summary.resumed_frames <= done.len() - 3,
        "resumed {} of {} finished frames, 3 of them damaged",
        summary.resumed_frames,
        done.len()
    );
    let whole = root.path().join("whole");
    run(&s, &whole, &GenerateOptions::default());
    assert_eq!(files(&whole), files(&killed));
    // Resuming a finished job is a no-op.
    let again = generate(&s, &killed, &resume, &|_| {}).expect("resume finished");
    assert_eq!(again.resumed_frames, 40);
    // ... while it is intact: a damaged finished dataset is refused, not vouched for.
    let depth = killed.join("depth/000004.exr");
    let bytes = std::fs::read(&depth).expect("depth");
    std::fs::write(&depth, &bytes[..bytes.len() - 1]).expect("truncate depth");
    let err = generate(&s, &killed, &resume, &|_| {}).expect_err("damaged dataset");
    assert!(err.is_bad_input(), "{err}");
    let message = err.to_string();
    assert!(
        message.contains("damaged") && message.contains("depth/000004.exr"),
        "{message}"
    );
}

#[test]
fn bad_input_found_at_a_later_patient_leaves_nothing() {
    // Four patients, each with its own small airway: a start 110 mm down the trachea fits
    // patient 1 (seed-derived) and not patient 3, whose trachea is shorter. Shard 1/2 owns
    // patients 1 and 3, so patient 1's files are written before patient 3 is found wrong.
    let text = r#"schema = 1
[scenario]
name = "four"
seed = 4
patients = 4
[airway]
preset = "adult"
host_points = 2000
[camera]
width = 32
height = 32
[flight]
kind = "route"
route = ["Trachea", "RMB"]
start_mm = 110.0
frames = 1
[render]
subframes = 1
[output]
shard_chunk_frames = 1
"#;
    let s = bronchosim_scenarios::from_str(text, "four.toml").expect("valid scenario");
    let root = tempfile::tempdir().expect("tempdir");
    let out = root.path().join("out");
    let shard = GenerateOptions {
        shard: "1/2".parse::<Shard>().expect("shard"),
        ..GenerateOptions::default()
    };
    let err = generate(&s, &out, &shard, &|_| {}).expect_err("patient 3's trachea is too short");
    assert!(err.is_bad_input(), "{err}");
    assert!(err.to_string().contains("patient 3"), "{err}");
    assert!(!out.exists(), "a failed job left {out:?} behind");
}
