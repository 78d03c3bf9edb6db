//! bronchosim's cross-crate integration tests: one binary, one module per topic, to keep
//! link time low.

mod airway_world;
mod bench_ci;
mod closed_loop;
mod fixtures;
mod generate;
mod track;
