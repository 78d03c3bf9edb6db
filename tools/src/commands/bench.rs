//! `bronchosim bench`: run a suite of closed-loop cases (scenario × method) and write the
//! paper-style tables, plots, `report.html` and `junit.xml`.

use std::path::PathBuf;

use bronchosim::dataset::Shard;
use bronchosim_scenarios::bench::{
    BUILTIN, BenchOptions, BenchProgress, BenchSummary, Method, builtin, merge_with,
    planned_frames, run_suite,
};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use crate::exit::{Classify as _, CliResult};

/// Arguments of `bronchosim bench`. Three forms, spelt out in the usage line because clap's
/// generated `[OPTIONS]` would hide that --suite and --out are required.
#[derive(Args)]
#[command(
    override_usage = "bronchosim bench --suite NAME --out DIR [--shard i/N] [--force]\n       \
                            bronchosim bench --merge SHARD_DIRS... --out DIR [--force]\n       \
                            bronchosim bench --list"
)]
pub struct BenchArgs {
    /// The suite to run: `ci` (short cases for CI, a few minutes) or `paper10` (ten synthetic
    /// patients, full procedures, all six methods: the paper's Tables 1 and 2). Required
    /// unless --list or --merge is given (a merge takes the suite from the shards).
    #[arg(
        long,
        value_name = "NAME",
        required_unless_present_any = ["list", "merge"],
        conflicts_with = "merge"
    )]
    pub suite: Option<String>,
    /// Output folder: bench.json, table.md, table.json, report.html, junit.xml, success.png
    /// and cases/<case>/<method>/ (gt.tum, est.tum, errors.csv, metrics.json) with each case's
    /// plots. Required unless --list is given.
    #[arg(long, value_name = "DIR", required_unless_present = "list")]
    pub out: Option<PathBuf>,
    /// Run only shard i of N (cases i, i+N, i+2N, …; 0-based), e.g. `--shard 0/4`; join the
    /// shards' folders afterwards with `--merge`.
    #[arg(long, value_name = "i/N", conflicts_with = "merge")]
    pub shard: Option<String>,
    /// Join the folders of `--shard i/N` runs (every i once) into --out instead of running.
    #[arg(long, value_name = "SHARD_DIRS", num_args = 1..)]
    pub merge: Vec<PathBuf>,
    /// Replace the files of a non-empty output folder (with --merge: the merged files replace
    /// those of the same name, `cases/` as a whole).
    #[arg(long)]
    pub force: bool,
    /// List the built-in suites, their cases and the methods, then exit.
    #[arg(long)]
    pub list: bool,
}

/// Runs `bronchosim bench`; exits 1 when a bound of the suite is missed.
pub fn run(args: &BenchArgs) -> CliResult {
    if args.list {
        return list();
    }
    let Some(out) = &args.out else {
        return Err(anyhow::anyhow!("--out is required")).bad_input();
    };
    let summary = if !args.merge.is_empty() {
        match merge_with(&args.merge, out, args.force) {
            Ok(s) => s,
            Err(e) if e.is_bad_input() => return Err(e).bad_input(),
            Err(e) => return Err(e).failed(),
        }
    } else {
        let name = args.suite.as_deref().unwrap_or("ci");
        let suite = builtin(name).bad_input()?;
        let shard: Shard = match &args.shard {
            Some(s) => s.parse().bad_input()?,
            None => Shard::WHOLE,
        };
        let total = planned_frames(&suite, shard).bad_input()?;
        let bar = ProgressBar::new(total.unwrap_or(0) as u64);
        bar.set_style(
            ProgressStyle::with_template(
                "{msg:>12} [{bar:40}] {pos}/{len} frames  {per_sec}  ETA {eta}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        bar.set_message(suite.name.clone());
        let progress = |p: BenchProgress| match p {
            BenchProgress::Frames { done } => bar.set_position(done as u64),
            BenchProgress::CaseStarted(id) => bar.println(format!("  started {id}")),
            BenchProgress::CaseDone(id) => bar.println(format!("  done    {id}")),
        };
        let options = BenchOptions {
            shard,
            force: args.force,
        };
        let started = std::time::Instant::now();
        let result = run_suite(&suite, out, &options, &progress);
        bar.finish_and_clear();
        match result {
            Ok(s) => {
                println!(
                    "suite {} ({} cases{}) took {:.1} s",
                    suite.name,
                    s.file.cases.len(),
                    s.file
                        .shard
                        .as_deref()
                        .map_or_else(String::new, |s| format!(", shard {s}")),
                    started.elapsed().as_secs_f64()
                );
                s
            }
            Err(e) if e.is_bad_input() => return Err(e).bad_input(),
            Err(e) => return Err(e).failed(),
        }
    };
    print_summary(&summary, out)
}

fn print_summary(s: &BenchSummary, out: &std::path::Path) -> CliResult {
    println!(
        "{:<14} {:>7} {:>16} {:>7} {:>7} {:>10} {:>9}",
        "method", "frames", "ATE mm", "SR-5", "SR-10", "recovered", "ms/frame"
    );
    for t in &s.tables.methods {
        println!(
            "{:<14} {:>7} {:>7.2} ± {:>6.2} {:>6.1}% {:>6.1}% {:>10} {:>9.1}",
            t.method.name(),
            t.all.frames,
            t.all.mean_mm(),
            t.all.std_mm(),
            100.0 * t.all.sr5(),
            100.0 * t.all.sr10(),
            t.recovered_share()
                .map_or_else(|| "–".to_owned(), |r| format!("{:.0}%", 100.0 * r)),
            t.ms_per_frame()
        );
    }
    if s.file.shard.is_none() {
        for (what, ok) in s.tables.paper_checks(&s.file) {
            println!("  {} {what}", if ok { "ok  " } else { "MISS" });
        }
    }
    println!("  -> {}/report.html", out.display());
    if !s.missed.is_empty() {
        let lines: Vec<String> = s
            .missed
            .iter()
            .map(|(place, m)| {
                format!(
                    "{place}: expect.{} {} but got {}",
                    m.field, m.bound, m.observed
                )
            })
            .collect();
        return Err(anyhow::anyhow!(
            "{} bound(s) missed:\n  {}",
            lines.len(),
            lines.join("\n  ")
        ))
        .failed();
    }
    Ok(())
}

fn list() -> CliResult {
    for (name, _) in BUILTIN {
        let suite = builtin(name).failed()?;
        println!("{name}: {}", suite.description);
        for c in &suite.cases {
            let methods: Vec<&str> = c.methods.iter().map(|m| m.name()).collect();
            println!(
                "  {:<14} {:<22} {}{}",
                c.id(),
                c.scenario,
                methods.join(", "),
                c.frames
                    .map_or_else(String::new, |f| format!(" ({f} frames)"))
            );
        }
    }
    println!("methods:");
    for m in Method::ALL {
        println!("  {:<14} {}", m.name(), m.description());
    }
    Ok(())
}
