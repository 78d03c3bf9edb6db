//! `bronchosim contact-sheet`: a PNG grid of a dataset's frames (rgb, clean, depth, masks).

use std::path::{Path, PathBuf};

use anyhow::{Context as _, anyhow};
use bronchosim::dataset::{Manifest, contact_sheet_of, write_atomic};
use bronchosim::images::encode_rgb_png;
use clap::Args;

use crate::exit::{Classify as _, CliResult};

/// Arguments of `bronchosim contact-sheet`.
#[derive(Args)]
pub struct ContactSheetArgs {
    /// A dataset folder written by `bronchosim generate` (with its manifest.json).
    #[arg(value_name = "DIR")]
    pub dataset: PathBuf,
    /// Frames to show, evenly spread over the flight (one column each; at least 1).
    #[arg(long, default_value_t = 8)]
    pub columns: usize,
    /// Which patient of a multi-patient dataset.
    #[arg(long, default_value_t = 0)]
    pub patient: usize,
    /// The PNG to write: a `.png` path whose folder exists, outside the dataset folder (default:
    /// `DIR-contact-sheet.png` beside the dataset folder, so the dataset's manifest stays exact).
    #[arg(long, value_name = "FILE.png")]
    pub out: Option<PathBuf>,
}

/// Runs `bronchosim contact-sheet`.
pub fn run(args: &ContactSheetArgs) -> CliResult {
    if args.columns == 0 {
        return Err(anyhow!("--columns must be at least 1")).bad_input();
    }
    let manifest = Manifest::load(&args.dataset).bad_input()?;
    let out = match &args.out {
        Some(out) => out.clone(),
        None => default_out(&args.dataset),
    };
    // Checked before drawing: a bad --out should not cost a sheet's worth of decoding first.
    check_out(&out, &args.dataset).bad_input()?;
    if args.patient >= manifest.frames.len() || manifest.frames[args.patient].is_none() {
        return Err(anyhow!(
            "--patient {} is not in this dataset (it has {} patients): {}",
            args.patient,
            manifest.frames.len(),
            args.dataset.display()
        ))
        .bad_input();
    }
    let sheet =
        contact_sheet_of(&args.dataset, &manifest, args.patient, args.columns).bad_input()?;
    let png = encode_rgb_png(sheet.as_raw(), sheet.width(), sheet.height())
        .context("cannot encode the contact sheet as PNG")
        .failed()?;
    // Under a temporary name and renamed: an interrupted run leaves no half-written PNG.
    write_atomic(&out, &png)
        .with_context(|| format!("--out {}: cannot write the contact sheet", out.display()))
        .failed()?;
    let shown = args.columns.min(manifest.frames[args.patient].unwrap_or(0));
    println!(
        "contact sheet of {shown} frames ({}×{} px) -> {}",
        sheet.width(),
        sheet.height(),
        out.display()
    );
    Ok(())
}

/// `DIR-contact-sheet.png` beside the dataset folder `DIR`. A folder given as `.` or `..` has
/// no name of its own, so its real path names it.
fn default_out(dataset: &Path) -> PathBuf {
    let named = match dataset.file_name() {
        Some(_) => dataset.to_path_buf(),
        None => dataset
            .canonicalize()
            .unwrap_or_else(|_| dataset.to_path_buf()),
    };
    let name = named.file_name().map_or_else(
        || "dataset".to_owned(),
        |n| n.to_string_lossy().into_owned(),
    );
    named.with_file_name(format!("{name}-contact-sheet.png"))
}

/// Why `out` cannot take the sheet: it must be a `.png` file (not a folder) in a folder that
/// exists, and outside `dataset`, whose manifest lists every file in it (a sheet written there
/// would make the dataset fail its check, or replace one of its frames).
fn check_out(out: &Path, dataset: &Path) -> anyhow::Result<()> {
    let allowed = "allowed a .png path whose folder exists, outside the dataset folder";
    if out.is_dir() {
        return Err(anyhow!("--out {} is a folder: {allowed}", out.display()));
    }
    let is_png = out
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"));
    if !is_png {
        return Err(anyhow!(
            "--out {} does not end in .png (the sheet is a PNG image): {allowed}",
            out.display()
        ));
    }
    let parent = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    if !parent.is_dir() {
        return Err(anyhow!(
            "--out {}: folder {} does not exist: {allowed}",
            out.display(),
            parent.display()
        ));
    }
    let (Ok(parent), Ok(dataset_abs)) = (parent.canonicalize(), dataset.canonicalize()) else {
        return Ok(());
    };
    if parent.starts_with(&dataset_abs) {
        return Err(anyhow!(
            "--out {} is inside the dataset folder {}, whose manifest lists every file in it (the \
             sheet would replace a dataset file or make the dataset fail its check): {allowed}, \
             e.g. the default {}-contact-sheet.png beside it",
            out.display(),
            dataset.display(),
            dataset.display()
        ));
    }
    Ok(())
}
