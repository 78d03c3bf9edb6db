//! The AbsRel of the ONNX depth fixture on a generated dataset (issue 7, item 2): how well the
//! inverse-square model `tools/onnx_fixtures/depth_inverse_square.onnx` estimates relative depth
//! from rendered frames, after the least-squares scale-and-shift fit
//! ([`bronchosim_tracker::cues::absrel_after_fit`]), against the dataset's true depth.
//!
//! A measurement on data made outside the test, so it is ignored by default. Run:
//!
//! ```sh
//! cargo run --release -- generate quickstart --out /tmp/qs
//! BRONCHOSIM_DATASET=/tmp/qs cargo test --release -p bronchosim-tracker --features onnx \
//!     --test onnx_dataset_absrel -- --ignored --nocapture
//! ```
//!
//! It reads every `clean/*.png` (frames without artifacts) and `rgb/*.png` (with them) with
//! `depth/*.exr`, runs the fixture at 378×378 (output kind `depth`), and prints the mean and
//! median AbsRel per folder next to those of the frame's brightness taken as depth (green
//! channel, also monotonic in distance but not affine in it).

use std::path::{Path, PathBuf};

use bronchosim_tracker::cues::onnx::OnnxDepthCue;
use bronchosim_tracker::cues::{
    CueInput, CueSource, DepthCue, DepthKind, DepthOutput, OnnxDepthParams, RgbFrame,
    absrel_after_fit,
};

fn frames(dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(Result::ok)
                .map(|e| e.path())
                .filter(|p| p.extension().is_some_and(|x| x == "png"))
                .collect()
        })
        .unwrap_or_default();
    files.sort();
    files
}

fn summary(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    (mean, v[v.len() / 2])
}

#[test]
#[ignore = "needs a generated dataset in BRONCHOSIM_DATASET"]
fn depth_fixture_absrel_on_a_generated_dataset() {
    let Some(root) = std::env::var_os("BRONCHOSIM_DATASET").map(PathBuf::from) else {
        panic!("set BRONCHOSIM_DATASET to a folder made by `bronchosim generate`");
    };
    let model = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../tools/onnx_fixtures/depth_inverse_square.onnx");
    let mut cue = OnnxDepthCue::load(&OnnxDepthParams {
        output: DepthOutput::Depth,
        ..OnnxDepthParams::new(model)
    })
    .unwrap_or_else(|e| panic!("{e}"));
    let mut measured = 0;
    for folder in ["clean", "rgb"] {
        let files = frames(&root.join(folder));
        if files.is_empty() {
            println!("{folder}/: no frames");
            continue;
        }
        let (mut model_absrel, mut brightness_absrel) = (Vec::new(), Vec::new());
        for (i, png) in files.iter().enumerate() {
            let rgb = image::open(png)
                .unwrap_or_else(|e| panic!("{e}: {}", png.display()))
                .to_rgb8();
            let (w, h) = rgb.dimensions();
            let stem = png.file_stem().and_then(|s| s.to_str()).expect("name");
            let exr = root.join("depth").join(format!("{stem}.exr"));
            let (dw, dh, depth_mm) = bronchosim::images::read_depth_exr(&exr)
                .unwrap_or_else(|e| panic!("{e}: {}", exr.display()));
            assert_eq!((dw, dh), (w, h), "{}", exr.display());
            let clip = [RgbFrame {
                width: w,
                height: h,
                pixels: rgb.as_raw(),
            }];
            let input = CueInput {
                index: i,
                t_s: 0.0,
                clip: &clip,
                truth: None,
            };
            let cues = cue.cues(&input).unwrap_or_else(|e| panic!("{e}"));
            let depth = cues.depth.expect("a depth map");
            if let Some(a) = absrel_after_fit(&depth, &depth_mm, w, h) {
                model_absrel.push(a);
            }
            let brightness = DepthCue {
                width: w,
                height: h,
                values: rgb
                    .as_raw()
                    .chunks_exact(3)
                    .map(|p| f32::from(p[1]))
                    .collect(),
                kind: DepthKind::Relative,
            };
            if let Some(a) = absrel_after_fit(&brightness, &depth_mm, w, h) {
                brightness_absrel.push(a);
            }
        }
        let n = model_absrel.len();
        let (mean, median) = summary(model_absrel);
        let (b_mean, b_median) = summary(brightness_absrel);
        println!(
            "{folder}/: {n} frames, fixture AbsRel mean {mean:.3} median {median:.3}; \
             brightness as depth mean {b_mean:.3} median {b_median:.3}"
        );
        if folder == "clean" {
            assert!(mean < 0.3 && mean < b_mean, "{mean} vs {b_mean}");
        }
        measured += n;
    }
    assert!(measured > 0, "no frames under {}", root.display());
}
