//! # bronchosim-scenarios — scenario files, the bundled library, runs and suites
//!
//! A scenario is a versioned TOML file that fixes everything about a run (airway, camera,
//! flight, artifacts, rendering, output) so that a run is reproducible from the file alone.
//! Every section and field is documented in `scenarios/README.md`.
//!
//! - [`load`] and [`from_str`] read and check a file; [`Scenario::to_toml`] writes it back.
//! - [`ScenarioError`] names the file, line, column and field of every problem and says what
//!   is allowed.
//! - [`library`] holds the bundled files of `scenarios/library/`.
//!
//! ```
//! let text = r#"
//! schema = 1
//!
//! [scenario]
//! name = "short-route"
//! seed = 7
//!
//! [flight]
//! kind = "route"
//! route = ["Trachea", "RMB", "RIB"]
//! duration_s = 4.0
//! "#;
//! let scenario = bronchosim_scenarios::from_str(text, "short-route.toml")?;
//! assert_eq!(scenario.camera().map(|c| c.width), Ok(256));
//!
//! let bad = text.replace("duration_s = 4.0", "duration_s = -4.0");
//! let err = bronchosim_scenarios::from_str(&bad, "short-route.toml").unwrap_err();
//! assert_eq!(err.field(), Some("flight.duration_s"));
//! assert!(err.to_string().ends_with("line 11, column 14: short-route.toml"), "{err}");
//! # Ok::<(), bronchosim_scenarios::ScenarioError>(())
//! ```

pub mod airway;
pub mod bench;
pub mod camera;
pub mod cues;
mod error;
pub mod expect;
pub mod generate;
pub mod junit;
pub mod library;
pub mod output;
pub mod plots;
pub mod render;
pub mod run;
mod schema;
pub mod simulate;
mod spans;
pub mod track;

pub use error::{Location, Problem, ScenarioError};
pub use schema::{
    MAX_FILE_BYTES, MAX_PATIENTS, MAX_SEED, SCHEMA_VERSION, Scenario, ScenarioInfo, from_str, load,
    locate_field,
};
