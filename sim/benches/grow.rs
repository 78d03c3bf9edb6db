//! Growth speed: `grow(&TreeParams::adult(), 7)`, the adult preset (target: well under 200 ms).
//!
//! Run with `cargo bench -p bronchosim --bench grow`.

use bronchosim::anatomy::{TreeParams, grow};
use criterion::{Criterion, criterion_group, criterion_main};

fn grow_adult(c: &mut Criterion) {
    let params = TreeParams::adult();
    c.bench_function("grow adult seed 7", |b| {
        b.iter(|| grow(std::hint::black_box(&params), std::hint::black_box(7)))
    });
}

criterion_group!(benches, grow_adult);
criterion_main!(benches);
