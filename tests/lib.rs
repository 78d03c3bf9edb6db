//! Shared helpers for bronchosim's cross-crate integration tests (see `tests.rs`).
