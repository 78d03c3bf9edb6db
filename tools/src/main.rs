//! The `bronchosim` command line: argument parsing, progress bars and exit codes only; the work
//! happens in the library crates.

mod commands;
mod exit;
mod output;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// bronchosim: procedural bronchoscopy simulator, training-set generator and closed-loop
/// tracker test bench.
///
/// Exit codes: 0 success, 1 the job failed, 2 bad input or usage.
#[derive(Parser)]
#[command(name = "bronchosim", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Grow a bronchial tree, mesh it, and write airway.json, airway.glb, airway.ply and
    /// morphometry.json into a folder.
    ///
    /// Example: bronchosim grow --seed 7 --out out/p7
    Grow(commands::grow::GrowArgs),
    /// Compare an estimated trajectory with the truth: ATE (mean ± std, RMSE), SR-5, SR-10 and
    /// orientation error, with no alignment (the tracker works in CT coordinates), as
    /// `evo_ape tum gt.tum est.tum` computes them.
    ///
    /// Example: bronchosim eval --gt out/run/gt.tum --est out/run/est.tum
    Eval(commands::eval::EvalArgs),
    /// Render one bronchoscope frame of an airway folder from a pose: rgb.png, depth.exr (one
    /// f32 channel `Z`, camera z in mm), normals.exr, ids.png (16-bit branch ids, 65535 = none),
    /// labels.json (camera branch and landmarks) and camera.json.
    ///
    /// Example (after `bronchosim grow --seed 7 --out out/p7`, whose trachea is centred near
    /// x = −8.7, y = −13.6 mm at z = 60 mm): bronchosim render --airway out/p7 --pose
    /// "-8.7 -13.6 60 1 0 0 0" --out out/frame
    Render(commands::render::RenderArgs),
    /// Write a training set from a scenario: manifest.json, airway.glb/json/ply, camera.json,
    /// poses.tum, frames.jsonl and rgb/, clean/, depth/, normals/, ids/, masks/ per frame.
    ///
    /// Example: bronchosim generate --out out/quickstart
    Generate(commands::generate::GenerateArgs),
    /// Join the folders of `generate --shard i/N` runs into the dataset an unsharded run writes
    /// (checks that they are one job, complete, and match their manifests).
    ///
    /// Example: bronchosim merge out/s0 out/s1 --out out/merged
    Merge(commands::merge::MergeArgs),
    /// Write a PNG grid of a dataset's frames: rgb, clean, depth and artifact masks.
    ///
    /// Example: bronchosim contact-sheet out/quickstart
    ContactSheet(commands::contact_sheet::ContactSheetArgs),
    /// Fly a scenario closed loop: render, make cues, track with PANSv2, score against the
    /// truth. Writes gt.tum, est.tum (evo reads both), errors.csv and metrics.json; exits 1
    /// when the scenario's [expect] bounds are missed.
    ///
    /// Example: bronchosim run --out out/run
    Run(commands::run::RunArgs),
    /// Run a suite of closed-loop cases (scenario × method: depth-reg, no-reinit, pansv2 and
    /// the ablations) in parallel, deterministically, and write the paper-style tables
    /// (table.md, table.json), plots, report.html and junit.xml; exits 1 when a bound is
    /// missed, naming the case and the metric.
    ///
    /// Example: bronchosim bench --suite ci --out out/ci
    Bench(commands::bench::BenchArgs),
    /// Track a recorded video (a folder of PNG/JPEG frames) through an airway with ONNX depth
    /// (and landmark) networks: writes est.tum (TUM, for `bronchosim eval` and evo),
    /// frames.csv (per frame: cost, failed, re-initialised, evaluations, branch, terms),
    /// summary.json and overlays/ (the virtual view at the estimate over the real frame, with
    /// detected and projected landmarks), to see whether the tracker locks on.
    ///
    /// Example, on a dataset from `bronchosim generate --out out/ds` (the first line of its
    /// poses.tum, without the time, is the first frame's pose): bronchosim track --airway out/ds
    /// --frames out/ds/rgb --camera out/ds/camera.json --init "$(head -n1 out/ds/poses.tum |
    /// cut -d' ' -f2-)" --depth-model bundled:depth-inverse-square --out out/track
    Track(commands::track::TrackArgs),
    /// List the bundled scenario library, or check a scenario file.
    ///
    /// Example: bronchosim scenarios check my-scenario.toml
    Scenarios(commands::scenarios::ScenariosArgs),
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    let result = match cli.command {
        Command::Grow(args) => commands::grow::run(&args),
        Command::Eval(args) => commands::eval::run(&args),
        Command::Render(args) => commands::render::run(&args),
        Command::Generate(args) => commands::generate::run(&args),
        Command::Merge(args) => commands::merge::run(&args),
        Command::ContactSheet(args) => commands::contact_sheet::run(&args),
        Command::Run(args) => commands::run::run(&args),
        Command::Bench(args) => commands::bench::run(&args),
        Command::Scenarios(args) => commands::scenarios::run(&args),
        Command::Track(args) => commands::track::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", e.message());
            e.exit_code()
        }
    }
}
