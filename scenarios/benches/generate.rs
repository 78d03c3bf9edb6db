//! End-to-end generation (issue 4, item 8): the bundled quickstart, 150 frames at 256×256 with
//! all six channels written, per backend.
//!
//! - `generate_quickstart/cpu`: the CPU renderer;
//! - `generate_quickstart/gpu` (with `--features gpu`): the wgpu renderer on whatever adapter
//!   exists, skipped with the reason when there is none.
//!
//! Each iteration is a whole `generate` run into the same folder (`force`). What criterion
//! times is the run's frame loop (`GenerateSummary::frames_s`: every frame rendered, blurred,
//! given its artifacts and labels, encoded and written, in parallel over frames), and its
//! throughput is frames/s: the rate a long dataset approaches. Building the airway (≈ 1.7 s on
//! the 2-core dev machine) and writing the manifest are printed per run, not timed, since
//! they do not grow with the frames.
//!
//! Run: `cargo bench -p bronchosim-scenarios --bench generate` (add `--features gpu` for the
//! GPU row). About a minute per backend (ten runs of 3–4 s on the CPU).

use std::path::Path;
use std::time::{Duration, Instant};

use bronchosim_scenarios::generate::{GenerateOptions, generate};
use bronchosim_scenarios::render::Backend;
use criterion::{Criterion, SamplingMode, Throughput, criterion_group, criterion_main};

fn bench_generate(c: &mut Criterion) {
    let scenario = bronchosim_scenarios::library::get("quickstart").expect("bundled");
    let out = tempfile::tempdir().expect("tempdir");
    let mut backends = vec![Backend::Cpu];
    if cfg!(feature = "gpu") {
        backends.push(Backend::Gpu);
    }
    let mut group = c.benchmark_group("generate_quickstart");
    group
        .sampling_mode(SamplingMode::Flat)
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(40));
    for backend in backends {
        let options = GenerateOptions {
            force: true,
            backend: Some(backend),
            ..GenerateOptions::default()
        };
        let dir = out.path().join(format!("{backend:?}"));
        let run = |dir: &Path| {
            let clock = Instant::now();
            let summary = generate(&scenario, dir, &options, &|_| {}).expect("generates");
            (summary, clock.elapsed().as_secs_f64())
        };
        let (first, whole_s) = run(&dir);
        if let Some(why) = first.fallback {
            eprintln!("generate_quickstart/{backend:?}: skipped, no GPU renderer ({why})");
            continue;
        }
        eprintln!(
            "generate_quickstart/{backend:?}: {} frames, whole run {whole_s:.2} s \
             ({:.1} frames/s), frame loop {:.2} s ({:.1} frames/s)",
            first.frames,
            first.frames as f64 / whole_s,
            first.frames_s,
            first.frames as f64 / first.frames_s,
        );
        group.throughput(Throughput::Elements(first.frames as u64));
        group.bench_function(format!("{backend:?}").to_lowercase(), |b| {
            b.iter_custom(|iters| {
                (0..iters)
                    .map(|_| Duration::from_secs_f64(run(&dir).0.frames_s))
                    .sum()
            });
        });
    }
    group.finish();
}

criterion_group!(benches, bench_generate);
criterion_main!(benches);
