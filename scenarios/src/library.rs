//! The bundled scenario library: the files of `scenarios/library/`, compiled into the crate so
//! that they work from any working directory.
//!
//! ```
//! let quickstart = bronchosim_scenarios::library::get("quickstart")?;
//! assert_eq!(quickstart.scenario.name, "quickstart");
//! for entry in bronchosim_scenarios::library::list() {
//!     println!("{:<24} {}", entry.name, entry.summary());
//! }
//! # Ok::<(), bronchosim_scenarios::ScenarioError>(())
//! ```

use crate::error::ScenarioError;
use crate::schema::{Scenario, from_str};

/// The scenario a run uses when none is named.
pub const DEFAULT: &str = "quickstart";

/// One bundled scenario file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Entry {
    /// Its name: the file name without `.toml`.
    pub name: &'static str,
    /// The file's text, comments included.
    pub text: &'static str,
}

macro_rules! bundled {
    ($($name:literal),* $(,)?) => {
        [$(Entry {
            name: $name,
            text: include_str!(concat!("../library/", $name, ".toml")),
        }),*]
    };
}

/// Every bundled file, in the order `list` gives them (the default first, then by name).
const ENTRIES: [Entry; 21] = bundled![
    "quickstart",
    "bubbles-at-carina",
    "breathing-left-lower",
    "clean-lll",
    "clean-lul",
    "clean-rll",
    "clean-rml",
    "clean-rul",
    "fast-withdrawal-blur",
    "fisheye",
    "landmark-swaps",
    "large-patient",
    "mucus-on-lens",
    "onnx-depth",
    "over-exposure",
    "paper-procedure",
    "poor-depth-cues",
    "small-patient",
    "survey-both-lungs",
    "wall-contact-red-out",
    "worst-case",
];

impl Entry {
    /// What the scenario is for: the first comment line of the file, without its `#`.
    pub fn summary(&self) -> &'static str {
        self.text
            .lines()
            .map(str::trim)
            .find_map(|line| line.strip_prefix('#'))
            .map(str::trim)
            .unwrap_or("")
    }

    /// The path error messages give for this file.
    pub fn path_for_messages(&self) -> String {
        format!("scenarios/library/{}.toml", self.name)
    }

    /// Reads and checks the file.
    pub fn load(&self) -> Result<Scenario, ScenarioError> {
        from_str(self.text, &self.path_for_messages())
    }
}

/// Every bundled scenario file, the default first.
pub fn list() -> &'static [Entry] {
    &ENTRIES
}

/// The bundled file called `name`, if there is one.
pub fn entry(name: &str) -> Option<Entry> {
    ENTRIES.iter().copied().find(|e| e.name == name)
}

/// Reads and checks the bundled scenario called `name`.
pub fn get(name: &str) -> Result<Scenario, ScenarioError> {
    match entry(name) {
        Some(e) => e.load(),
        None => Err(ScenarioError::NotInLibrary {
            name: name.to_owned(),
            allowed: ENTRIES
                .iter()
                .map(|e| e.name)
                .collect::<Vec<_>>()
                .join(", "),
        }),
    }
}

#[cfg(test)]
mod tests {
    use bronchosim::anatomy::{AirwayTree, grow};
    use bronchosim::flight::FlightKind;

    use super::*;
    use crate::airway::AirwaySource;

    /// Whether `name` is `ancestor` or lies below it in `tree`.
    fn descends(tree: &AirwayTree, name: &str, ancestor: &str) -> bool {
        let id = |n: &str| {
            tree.branch_by_name(n)
                .map(|b| b.id)
                .unwrap_or_else(|| panic!("the grown tree has no {n}"))
        };
        tree.path_from_root(id(name)).contains(&id(ancestor))
    }

    #[test]
    fn bundled_routes_follow_a_grown_tree() {
        for entry in list() {
            let s = entry.load().unwrap_or_else(|e| panic!("{e}"));
            let Ok(AirwaySource::Grow(params)) = s.airway_source() else {
                continue;
            };
            if s.flight.kind != FlightKind::Route {
                continue;
            }
            let tree = grow(&params, s.scenario.seed).unwrap_or_else(|e| panic!("{e}"));
            let route = &s.flight.route;
            for pair in route.windows(2) {
                assert!(
                    descends(&tree, &pair[1], &pair[0]) && pair[0] != pair[1],
                    "{}: {} is not below {}",
                    entry.name,
                    pair[1],
                    pair[0]
                );
            }
            for w in &s.flight.withdrawals {
                assert!(route.contains(&w.to), "{}: {} not passed", entry.name, w.to);
                let mut from = w.to.as_str();
                for next in &w.then {
                    assert!(
                        descends(&tree, next, from) && next != from,
                        "{}: {next} is not below {from}",
                        entry.name
                    );
                    from = next;
                }
            }
        }
    }

    #[test]
    fn every_bundled_file_parses_validates_and_round_trips() {
        for entry in list() {
            let scenario = entry
                .load()
                .unwrap_or_else(|e| panic!("{}: {e}", entry.name));
            assert_eq!(
                scenario.scenario.name, entry.name,
                "name matches the file name"
            );
            assert!(
                entry.text.trim_start().starts_with('#') && !entry.summary().is_empty(),
                "{} starts with a comment saying what it is for",
                entry.name
            );
            let text = scenario.to_toml().expect("writes");
            let again = from_str(&text, "round trip").unwrap_or_else(|e| panic!("{e}\n{text}"));
            assert_eq!(again, scenario, "{} round-trips", entry.name);
        }
    }

    /// A file added to `library/` but not to `ENTRIES` would be silently left out.
    #[test]
    fn every_file_in_the_folder_is_bundled() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("library");
        let mut on_disk: Vec<String> = std::fs::read_dir(&dir)
            .expect("the library folder")
            .filter_map(Result::ok)
            .filter_map(|e| {
                let name = e.file_name().into_string().ok()?;
                name.strip_suffix(".toml").map(str::to_owned)
            })
            .collect();
        on_disk.sort();
        let mut bundled: Vec<String> = list().iter().map(|e| e.name.to_owned()).collect();
        bundled.sort();
        assert_eq!(on_disk, bundled);
        assert!(bundled.len() >= 15, "{bundled:?}");
    }

    #[test]
    fn names_are_unique_and_the_default_is_first() {
        assert_eq!(list()[0].name, DEFAULT);
        for (i, e) in list().iter().enumerate() {
            assert!(!list()[..i].iter().any(|o| o.name == e.name), "{}", e.name);
        }
        let err = get("quickstrat").expect_err("typo");
        assert!(err.to_string().contains("quickstart"), "{err}");
    }
}
