//! How far the warped exposure (`[render] subframe_source = "warp"`) is from rendered sub-frames
//! on a library scenario's frames: every fifth frame of patient 0, mean |Δ| over the bytes
//! against the rendered exposure, and the same for the sharp frame (how much blur there is).
//!
//! `cargo run --release -p bronchosim-scenarios --example warp_check -- [SCENARIO] [SHUTTER_SCALE]`
//! (defaults `quickstart` and 1; a scale of 4 makes the shutter four times as long; a scenario
//! without an exposure gets quickstart's 20 ms).

use std::path::Path;
use std::time::Instant;

use bronchosim::artifacts::blur_length_px;
use bronchosim::render::Channels;
use bronchosim_scenarios::render::{Backend, SubframeSource};
use bronchosim_scenarios::simulate::{PatientWorld, Renderer, accumulate_exposure};

fn mean_abs_diff(a: &[u8], b: &[u8]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| f64::from(x.abs_diff(*y)))
        .sum::<f64>()
        / a.len() as f64
}

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let name = args.next().unwrap_or_else(|| "quickstart".to_owned());
    let shutter_scale: f64 = match args.next() {
        Some(s) => s.parse()?,
        None => 1.0,
    };
    let scenario = bronchosim_scenarios::library::get(&name)?;
    let world = PatientWorld::build(&scenario, 0, Path::new("."))?;
    let (renderer, _, _) = Renderer::new(Backend::Cpu, &world)?;
    // A scenario of sharp frames is measured at quickstart's 20 ms exposure.
    let base_shutter_s = if scenario.render.shutter_s > 0.0 {
        scenario.render.shutter_s
    } else {
        0.02
    };
    let shutter_s = base_shutter_s * shutter_scale;
    let subframes = scenario.render.subframes.max(2);
    let (mut warp_sum, mut sharp_sum, mut count) = (0.0, 0.0, 0usize);
    let (mut render_s, mut warp_s) = (0.0, 0.0);
    for index in (0..world.flight.frame_count()).step_by(5) {
        let pose = world
            .flight
            .sample(world.flight.frame_time_s(index))
            .world_from_camera;
        let subposes = world.subframe_poses(index, shutter_s, subframes);
        if subposes.is_empty() {
            continue;
        }
        let clean = renderer.render(&world, &[pose], Channels::ALL)?.remove(0);
        let exposure = |source| -> anyhow::Result<(Vec<u8>, f64)> {
            let clock = Instant::now();
            let bytes = accumulate_exposure(&world, &renderer, &clean, &pose, &subposes, source)?;
            Ok((bytes, clock.elapsed().as_secs_f64()))
        };
        let (rendered, seconds) = exposure(SubframeSource::Render)?;
        render_s += seconds;
        let (warped, seconds) = exposure(SubframeSource::Warp)?;
        warp_s += seconds;
        let blur_px = blur_length_px(
            &world.camera,
            &clean.depth_mm,
            &subposes[0],
            &subposes[subposes.len() - 1],
        );
        let warp_err = mean_abs_diff(&warped, &rendered);
        let sharp_err = mean_abs_diff(clean.rgb.as_flattened(), &rendered);
        let mut diffs: Vec<u8> = warped
            .iter()
            .zip(&rendered)
            .map(|(a, b)| a.abs_diff(*b))
            .collect();
        diffs.sort_unstable();
        println!(
            "frame {index:5}  blur {blur_px:5.2} px  warped vs rendered: mean {warp_err:.3}, \
             p99 {}, max {}  sharp vs rendered: mean {sharp_err:.3}",
            diffs[diffs.len() * 99 / 100],
            diffs[diffs.len() - 1],
        );
        warp_sum += warp_err;
        sharp_sum += sharp_err;
        count += 1;
    }
    anyhow::ensure!(count > 0, "no frame of `{name}` has an exposure to blur");
    let n = count as f64;
    println!(
        "{count} frames: warped vs rendered {:.3}/255, sharp vs rendered {:.3}/255; \
         wall ms an exposure: rendered {:.1}, warped {:.1}",
        warp_sum / n,
        sharp_sum / n,
        render_s * 1e3 / n,
        warp_s * 1e3 / n,
    );
    Ok(())
}
