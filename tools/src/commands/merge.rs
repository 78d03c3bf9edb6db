//! `bronchosim merge`: shard folders → the dataset the unsharded run writes.

use std::path::PathBuf;

use bronchosim::dataset::{DatasetError, merge};
use clap::Args;

use crate::exit::{Classify as _, CliResult};

/// Arguments of `bronchosim merge`.
#[derive(Args)]
pub struct MergeArgs {
    /// The folders written by `bronchosim generate --shard i/N`, every i once, in any order.
    #[arg(required = true, value_name = "SHARD_DIRS")]
    pub shards: Vec<PathBuf>,
    /// Output folder (must not exist or be empty).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
}

/// Runs `bronchosim merge`.
pub fn run(args: &MergeArgs) -> CliResult {
    let manifest = match merge(&args.shards, &args.out) {
        Ok(m) => m,
        // A file system failure is the job failing; everything else is what we were given.
        Err(e @ DatasetError::Io { .. }) => return Err(e).failed(),
        Err(e) => return Err(e).bad_input(),
    };
    println!(
        "merged {} shards: {} files, {} frames -> {}",
        args.shards.len(),
        manifest.files.len(),
        manifest.frames.iter().flatten().sum::<usize>(),
        args.out.display()
    );
    Ok(())
}
