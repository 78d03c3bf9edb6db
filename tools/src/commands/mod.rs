//! One module per subcommand.

pub mod bench;
pub mod contact_sheet;
pub mod eval;
pub mod generate;
pub mod grow;
pub mod merge;
pub mod render;
pub mod run;
pub mod scenario_arg;
pub mod scenarios;
pub mod track;
