//! `bronchosim contact-sheet`: a PNG grid of a dataset's frames (rgb, clean, depth, masks).

use std::path::PathBuf;

use anyhow::Context as _;
use bronchosim::dataset::{Manifest, contact_sheet, patient_dir};
use clap::Args;

use crate::exit::{Classify as _, CliResult};

/// Arguments of `bronchosim contact-sheet`.
#[derive(Args)]
pub struct ContactSheetArgs {
    /// A dataset folder written by `bronchosim generate` (with its manifest.json).
    #[arg(value_name = "DIR")]
    pub dataset: PathBuf,
    /// Frames to show, evenly spread over the flight (one column each).
    #[arg(long, default_value_t = 8)]
    pub columns: usize,
    /// Which patient of a multi-patient dataset.
    #[arg(long, default_value_t = 0)]
    pub patient: usize,
    /// The PNG to write (default: `DIR-contact-sheet.png` beside the dataset folder, so the
    /// dataset's manifest stays exact).
    #[arg(long, value_name = "FILE.png")]
    pub out: Option<PathBuf>,
}

/// Runs `bronchosim contact-sheet`.
pub fn run(args: &ContactSheetArgs) -> CliResult {
    let manifest = Manifest::load(&args.dataset).bad_input()?;
    let frames = manifest
        .frames
        .get(args.patient)
        .copied()
        .flatten()
        .with_context(|| {
            format!(
                "--patient {} is not in this dataset (it has {} patients): {}",
                args.patient,
                manifest.frames.len(),
                args.dataset.display()
            )
        })
        .bad_input()?;
    let dir = if manifest.frames.len() > 1 {
        args.dataset.join(patient_dir(args.patient))
    } else {
        args.dataset.clone()
    };
    if args.columns == 0 {
        return Err(anyhow::anyhow!("--columns must be at least 1")).bad_input();
    }
    let sheet = contact_sheet(&dir, frames, args.columns).bad_input()?;
    let out = args.out.clone().unwrap_or_else(|| {
        let name = args.dataset.file_name().map_or_else(
            || "dataset".to_owned(),
            |n| n.to_string_lossy().into_owned(),
        );
        args.dataset
            .with_file_name(format!("{name}-contact-sheet.png"))
    });
    sheet
        .save(&out)
        .with_context(|| format!("cannot write {}", out.display()))
        .failed()?;
    println!(
        "contact sheet of {} frames ({}×{} px) -> {}",
        args.columns.min(frames),
        sheet.width(),
        sheet.height(),
        out.display()
    );
    Ok(())
}
