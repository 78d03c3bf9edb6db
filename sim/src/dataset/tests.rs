use std::fs;
use std::path::Path;

use super::*;

#[test]
fn shards_parse_and_own_units_round_robin() {
    let s: Shard = "1/3".parse().expect("1/3");
    assert_eq!(s, Shard { index: 1, count: 3 });
    assert_eq!(s.to_string(), "1/3");
    let owned: Vec<usize> = (0..7).filter(|&u| s.owns(u)).collect();
    assert_eq!(owned, [1, 4]);
    for bad in ["3/3", "0/0", "1", "a/2", "-1/2", "1/2/3", "0/100001"] {
        assert!(bad.parse::<Shard>().is_err(), "{bad} accepted");
    }
    assert!(Shard::WHOLE.is_whole() && Shard::WHOLE.owns(5));
}

#[test]
fn atomic_writes_leave_no_temporaries_and_listing_skips_ours() {
    let dir = tempfile::tempdir().expect("tempdir");
    write_atomic(&dir.path().join("rgb/000000.png"), b"abc").expect("write");
    write_atomic(&dir.path().join("poses.tum"), b"0 0 0 0 0 0 0 1\n").expect("write");
    fs::create_dir_all(dir.path().join(PARTIAL_DIR)).expect("mkdir");
    fs::write(dir.path().join(PARTIAL_DIR).join("x"), b"resume state").expect("write");
    fs::write(dir.path().join("rgb/.000001.png.tmp-77"), b"half").expect("write");
    fs::write(dir.path().join(MANIFEST), b"{}").expect("write");
    let files = list_files(dir.path()).expect("list");
    let paths: Vec<&str> = files.iter().map(|f| f.path.as_str()).collect();
    assert_eq!(paths, ["poses.tum", "rgb/000000.png"]);
    assert_eq!(files[1].size, 3);
    // sha256("abc"), the FIPS 180-2 test vector.
    assert_eq!(
        files[1].sha256,
        "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    );
}

fn manifest(shard: Option<Shard>, files: Vec<FileEntry>, frames: usize) -> Manifest {
    Manifest {
        schema: DATASET_SCHEMA,
        bronchosim_version: "test".to_owned(),
        scenario: serde_json::json!({"name": "t"}),
        seeds: Seeds {
            scenario: 1,
            patients: vec![1],
        },
        shard,
        frames: vec![Some(frames)],
        conventions: Conventions::current(&[("bubbles", 1)]),
        files,
    }
}

/// A toy job of `frames` frames: shared `camera.json`, one `rgb/` file per frame and a
/// `frames.jsonl` line per frame, written for the frames `shard` owns (chunks of 2 frames).
fn write_job(dir: &Path, frames: usize, shard: Shard) -> Manifest {
    write_atomic(&dir.join("camera.json"), b"{\"model\":\"opencv\"}\n").expect("camera");
    let mut lines = String::new();
    for i in (0..frames).filter(|i| shard.owns(i / 2)) {
        write_atomic(
            &dir.join(frame_file("rgb", i, "png")),
            format!("px{i}").as_bytes(),
        )
        .expect("frame");
        lines.push_str(&format!("{{\"index\":{i},\"t\":{}}}\n", i as f64 / 15.0));
    }
    write_atomic(&dir.join("frames.jsonl"), lines.as_bytes()).expect("jsonl");
    let m = manifest(
        (!shard.is_whole()).then_some(shard),
        list_files(dir).expect("list"),
        frames,
    );
    m.save(dir).expect("manifest");
    m
}

#[test]
fn merged_shards_equal_the_unsharded_folder_byte_for_byte() {
    let root = tempfile::tempdir().expect("tempdir");
    let whole = root.path().join("whole");
    let whole_manifest = write_job(&whole, 7, Shard::WHOLE);
    let shards: Vec<_> = (0..3)
        .map(|i| {
            let d = root.path().join(format!("s{i}"));
            write_job(&d, 7, Shard { index: i, count: 3 });
            d
        })
        .collect();
    let out = root.path().join("merged");
    let merged = merge(&shards, &out).expect("merge");
    assert_eq!(merged, whole_manifest);
    for entry in list_files(&whole).expect("list") {
        assert_eq!(
            fs::read(whole.join(&entry.path)).expect("whole"),
            fs::read(out.join(&entry.path)).expect("merged"),
            "{}",
            entry.path
        );
    }
    assert_eq!(
        fs::read(whole.join(MANIFEST)).expect("m"),
        fs::read(out.join(MANIFEST)).expect("m")
    );
    merged.verify(&out).expect("verify");
}

#[test]
fn merge_refuses_missing_duplicate_corrupt_and_foreign_shards() {
    let root = tempfile::tempdir().expect("tempdir");
    let shards: Vec<_> = (0..2)
        .map(|i| {
            let d = root.path().join(format!("s{i}"));
            write_job(&d, 6, Shard { index: i, count: 2 });
            d
        })
        .collect();
    let out = root.path().join("out");
    let err = merge(&shards[..1], &out).expect_err("missing shard");
    assert!(err.to_string().contains("shard 1/2 is missing"), "{err}");
    let err = merge(&[shards[0].clone(), shards[0].clone()], &out).expect_err("twice");
    assert!(err.to_string().contains("given twice"), "{err}");
    assert!(!out.exists(), "a failed merge left {out:?}");

    // A frame file changed after the shard was written.
    fs::write(shards[1].join(frame_file("rgb", 2, "png")), b"tampered").expect("write");
    let err = merge(&shards, &out).expect_err("corrupt");
    assert!(
        err.to_string().contains("differs from the manifest"),
        "{err}"
    );
    assert!(!out.exists());

    // A shard of another job.
    let other = root.path().join("other");
    let mut m = write_job(&other, 6, Shard { index: 1, count: 2 });
    m.seeds.scenario = 2;
    m.save(&other).expect("save");
    let err = merge(&[shards[0].clone(), other], &out).expect_err("foreign");
    assert!(err.to_string().contains("different jobs"), "{err}");
}

#[test]
fn verify_catches_extra_and_missing_files() {
    let dir = tempfile::tempdir().expect("tempdir");
    let m = write_job(dir.path(), 3, Shard::WHOLE);
    m.verify(dir.path()).expect("fresh dataset verifies");
    fs::write(dir.path().join("stray.txt"), b"x").expect("write");
    assert!(m.verify(dir.path()).is_err());
    fs::remove_file(dir.path().join("stray.txt")).expect("rm");
    fs::remove_file(dir.path().join(frame_file("rgb", 1, "png"))).expect("rm");
    let err = m.verify(dir.path()).expect_err("missing");
    assert!(err.to_string().contains("missing"), "{err}");
}
