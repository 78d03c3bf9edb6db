//! # bronchosim-scenarios — scenario files, the bundled library, runs and suites
//!
//! A scenario is a versioned TOML file that fixes everything about a run (airway, camera,
//! flight, artifacts, rendering, output, cues, tracker, expectations) so that a run is
//! reproducible from the file alone. The schema, the bundled files in `scenarios/library/` and
//! the closed-loop runner live here.
