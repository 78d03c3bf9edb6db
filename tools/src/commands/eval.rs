//! `bronchosim eval`: ATE, SR-5 and SR-10 of an estimated trajectory against the truth.

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use bronchosim::pose::{PoseError, StampedPose, read_tum};
use bronchosim_tracker::metrics::{TrajectoryMetrics, frame_errors};
use clap::Args;

use crate::exit::{Classify as _, CliResult};

/// Arguments of `bronchosim eval`.
#[derive(Args)]
pub struct EvalArgs {
    /// Ground-truth trajectory, TUM format (`t tx ty tz qx qy qz qw`, seconds and mm).
    #[arg(long, value_name = "gt.tum")]
    pub gt: PathBuf,
    /// Estimated trajectory, TUM format; poses are matched to the truth by time stamp (1 µs).
    #[arg(long, value_name = "est.tum")]
    pub est: PathBuf,
    /// Print the metrics as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// Reads the trajectory a flag names; the error starts with the flag and its file, once.
fn read_flag(flag: &str, path: &Path) -> anyhow::Result<Vec<StampedPose>> {
    read_tum(path).map_err(|e| {
        let named = format!("{flag} {}", path.display());
        match e {
            PoseError::TumLine { line, reason, .. } => {
                anyhow::anyhow!("{named}, line {line}: {reason}")
            }
            PoseError::Io { source, .. } => anyhow::anyhow!("{named}: {source}"),
            other => anyhow::anyhow!("{named}: {other}"),
        }
    })
}

/// Runs `bronchosim eval`.
pub fn run(args: &EvalArgs) -> CliResult {
    let gt = read_flag("--gt", &args.gt).bad_input()?;
    let est = read_flag("--est", &args.est).bad_input()?;
    let errors = frame_errors(&gt, &est);
    let metrics = TrajectoryMetrics::from_errors(&errors)
        .with_context(|| {
            format!(
                "no estimated pose shares a time stamp with the truth: {} vs {}",
                args.est.display(),
                args.gt.display()
            )
        })
        .bad_input()?;
    if args.json {
        let text = serde_json::to_string_pretty(&metrics)
            .context("cannot serialise metrics")
            .failed()?;
        println!("{text}");
    } else {
        println!(
            "frames {} (of {} true)\nATE {:.3} ± {:.3} mm (RMSE {:.3}, median {:.3}, max {:.3})\n\
             SR-5 {:.1} %   SR-10 {:.1} %   orientation {:.2}° mean",
            metrics.frames,
            gt.len(),
            metrics.ate_mean_mm,
            metrics.ate_std_mm,
            metrics.ate_rmse_mm,
            metrics.ate_median_mm,
            metrics.ate_max_mm,
            100.0 * metrics.sr5,
            100.0 * metrics.sr10,
            metrics.angle_mean_deg,
        );
    }
    Ok(())
}
