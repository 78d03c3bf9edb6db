//! Bronchial tree anatomy: the data model and procedural growth.
//!
//! Central airways (trachea to the Boyden segmental bronchi) come from an anatomical template
//! with per-patient variation drawn from the seed; distal airways are grown by Kitaoka's
//! flow-dividing rules into lobe-shaped host volumes. [`grow`] does both; [`morphometry`]
//! summarises a tree per generation beside the Weibel and Horsfield reference values.

mod centerline;
mod clearance;
mod grow;
mod hosts;
mod kitaoka;
mod morphometry;
mod params;
mod template;
mod tree;

pub use grow::grow;
pub use morphometry::{
    GenerationStats, HORSFIELD, HorsfieldValues, LobeDepth, Morphometry, Stat, WEIBEL,
    WeibelValues, morphometry, morphometry_pooled,
};
pub use params::TreeParams;
pub use template::NAMES as CENTRAL_NAMES;
pub use tree::{AirwayTree, Branch, BranchId, Lobe};

/// Why a tree could not be grown.
#[derive(Debug, thiserror::Error)]
pub enum AnatomyError {
    /// A parameter is outside its documented range.
    #[error("invalid tree parameter `{field}` = {value}: allowed {allowed}")]
    InvalidParam {
        /// The `TreeParams` field.
        field: &'static str,
        /// The rejected value, as written.
        value: String,
        /// What is allowed.
        allowed: String,
    },
    /// A preset name that does not exist.
    #[error("unknown tree preset `{name}`: allowed adult, small, large")]
    UnknownPreset {
        /// The rejected name.
        name: String,
    },
}
