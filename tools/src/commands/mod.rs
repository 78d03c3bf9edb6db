//! One module per subcommand.

pub mod eval;
pub mod grow;
pub mod render;
