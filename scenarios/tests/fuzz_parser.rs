//! Fuzzing the scenario parser: [`bronchosim_scenarios::from_str`] and
//! [`bronchosim_scenarios::load`] must never panic, and every file they refuse must be refused
//! with an error that names the file, a line and column, and a field.
//!
//! The inputs, over 100,000 in all (checked at compile time by [`TOTAL_INPUTS`]):
//! - every prefix of every bundled library file, cut at every character boundary, every
//!   library file with one character removed, and every value line of every library file with
//!   its value replaced by every one of [`HOSTILE`] (exhaustive, deterministic);
//! - arbitrary strings, TOML-ish token soup and arbitrary bytes through `load`;
//! - library files cut at random byte offsets and with random byte edits;
//! - library files with one `key = value` line's value replaced by a hostile value (huge and
//!   tiny numbers, NaN and infinity, negative sizes, deep nesting, very long strings, wrong
//!   types, unicode, path traversal);
//! - library files with random keys, duplicate keys and table headers inserted;
//! - library files with several numbers scaled or shifted at once, so that more edits pass the
//!   per-field ranges and reach the checks across fields (and the write-back check);
//! - `output.subdir` and `scenario.name` built from traversal, separators, drive letters and
//!   device names: accepted only when they stay inside the output folder (and name one file).
//!
//! A file that is accepted must also write itself back (`Scenario::to_toml`) into text that
//! reads back into an equal scenario.
//!
//! The random cases use a fixed seed, so that a run is reproducible and CI does not fail on a
//! draw nobody can repeat; set `PROPTEST_RNG_SEED` to explore other draws.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Component, Path};
use std::sync::OnceLock;
use std::sync::atomic::{AtomicUsize, Ordering};

use bronchosim_scenarios::{Problem, ScenarioError, from_str, library, load};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed, TestCaseError};

/// The name every generated text is parsed under; each refusal must mention it.
const FILE: &str = "fuzz/generated-scenario.toml";

/// Random cases of each property below.
const CASES_ARBITRARY_TEXT: u32 = 10_000;
const CASES_TOKEN_SOUP: u32 = 20_000;
const CASES_ARBITRARY_BYTES: u32 = 3_000;
const CASES_RANDOM_CUTS: u32 = 8_000;
const CASES_BYTE_EDITS: u32 = 12_000;
const CASES_HOSTILE_VALUES: u32 = 6_000;
const CASES_KEY_INSERTIONS: u32 = 10_000;
const CASES_NUMERIC_PERTURBATIONS: u32 = 6_000;
const CASES_OUTPUT_PATHS: u32 = 5_000;
const CASES_NAMES: u32 = 3_000;

/// The smallest number of truncations: one per character boundary of every library file (the
/// bundled files hold about 15,300 characters); the loop asserts it.
const MIN_TRUNCATIONS: usize = 15_000;

/// The smallest number of single-character deletions: one per character outside whole-line
/// comments (about 10,200; deleting from a comment changes nothing); the loop asserts it.
const MIN_DELETIONS: usize = 10_000;

/// The smallest number of fixed hostile values tried: every one of [`HOSTILE`] in every value
/// line of every library file; the loop asserts it.
const MIN_FIXED_HOSTILE: usize = 30_000;

/// Every input this file runs, at least (the text and cut cases parse two inputs each).
const TOTAL_INPUTS: usize = MIN_TRUNCATIONS
    + MIN_DELETIONS
    + MIN_FIXED_HOSTILE
    + (2 * CASES_ARBITRARY_TEXT
        + CASES_TOKEN_SOUP
        + CASES_ARBITRARY_BYTES
        + 2 * CASES_RANDOM_CUTS
        + CASES_BYTE_EDITS
        + CASES_HOSTILE_VALUES
        + CASES_KEY_INSERTIONS
        + CASES_NUMERIC_PERTURBATIONS
        + CASES_OUTPUT_PATHS
        + CASES_NAMES) as usize;

const _: () = assert!(
    TOTAL_INPUTS >= 100_000,
    "the fuzz test runs at least 100,000 inputs"
);

/// A proptest configuration with `cases` cases, a fixed seed (unless `PROPTEST_RNG_SEED` is
/// set) and no regression files written into the source tree.
fn config(cases: u32) -> Config {
    let mut config = Config {
        cases,
        failure_persistence: None,
        // Shrinking a parser input can take long; a failure is readable without it.
        max_shrink_iters: 2_000,
        ..Config::default()
    };
    if std::env::var_os("PROPTEST_RNG_SEED").is_none() {
        config.rng_seed = RngSeed::Fixed(0x5ce7_a210);
    }
    config
}

/// Checks one refusal: a non-empty message that ends with the file (paths last), a location
/// inside (or just past) the text, and a field.
fn check_error(err: &ScenarioError, text: &str, file: &str) -> Result<(), String> {
    let msg = err.to_string();
    if msg.trim().is_empty() {
        return Err("empty message".to_owned());
    }
    if !msg.ends_with(file) {
        return Err(format!("message does not end with the file name: {msg}"));
    }
    let Some(at) = err.location() else {
        return Err(format!("no location: {msg}"));
    };
    let lines = text.split('\n').count();
    if at.file != file || at.line == 0 || at.line > lines || at.column == 0 {
        return Err(format!("bad location {at:?} ({lines} lines): {msg}"));
    }
    let Some(field) = err.field() else {
        return Err(format!("no field: {msg}"));
    };
    if let ScenarioError::Field { .. } = err
        && !msg.contains(field)
    {
        return Err(format!("message does not name field `{field}`: {msg}"));
    }
    Ok(())
}

/// Parses `text` as [`FILE`] and checks the outcome: a refusal is clear, an acceptance writes
/// itself back into an equal scenario. A panic is caught and reported with the input.
fn check_text(text: &str) -> Result<(), String> {
    let outcome = catch_unwind(AssertUnwindSafe(|| {
        let parsed = from_str(text, FILE);
        let written = parsed.as_ref().ok().map(|s| s.to_toml());
        (parsed, written)
    }));
    let Ok((parsed, written)) = outcome else {
        return Err(format!("from_str panicked on {text:?}"));
    };
    match (parsed, written) {
        (Err(err), _) => check_error(&err, text, FILE),
        (Ok(scenario), Some(Ok(toml))) => match from_str(&toml, "written.toml") {
            Ok(again) if again == scenario => Ok(()),
            Ok(again) => Err(format!(
                "written text reads back differently:\n{toml}\n{scenario:?}\n{again:?}"
            )),
            Err(e) => Err(format!("written text is refused ({e}):\n{toml}")),
        },
        (Ok(scenario), _) => Err(format!("accepted but cannot be written: {scenario:?}")),
    }
}

/// [`check_text`] for proptest.
fn prop_check(text: &str) -> Result<(), TestCaseError> {
    check_text(text).map_err(TestCaseError::fail)
}

/// The bundled files' texts.
fn library_texts() -> &'static [&'static str] {
    static TEXTS: OnceLock<Vec<&'static str>> = OnceLock::new();
    TEXTS.get_or_init(|| library::list().iter().map(|e| e.text).collect())
}

/// A bundled file, by index modulo the library's size.
fn library_text(i: usize) -> &'static str {
    let texts = library_texts();
    texts[i % texts.len()]
}

/// Cuts `text` at byte `at` (modulo its length + 1), moved back to a character boundary.
fn cut(text: &str, at: usize) -> &str {
    let mut at = at % (text.len() + 1);
    while !text.is_char_boundary(at) {
        at -= 1;
    }
    &text[..at]
}

/// One `key = value` line of a bundled file whose value can be replaced.
#[derive(Clone, Debug)]
struct ValueLine {
    /// Which file, an index into [`library_texts`].
    file: usize,
    /// Byte range of the value in the file (after `= `, up to a trailing comment or the end).
    value: std::ops::Range<usize>,
}

/// Every single-line `key = value` of the bundled files: the value parses as TOML on its own.
fn value_lines() -> &'static [ValueLine] {
    static LINES: OnceLock<Vec<ValueLine>> = OnceLock::new();
    LINES.get_or_init(|| {
        let mut lines = Vec::new();
        for (file, text) in library_texts().iter().enumerate() {
            let mut start = 0;
            for line in text.split_inclusive('\n') {
                let body = line.trim_end_matches('\n');
                if let Some(eq) = body.find(" = ")
                    && !body.trim_start().starts_with('#')
                    && toml::from_str::<toml::Table>(body).is_ok()
                {
                    let value_start = eq + 3;
                    // Keep a trailing comment out of the value: `x = 1   # why`.
                    let value_end = body.find("   #").unwrap_or(body.len());
                    if value_end > value_start {
                        lines.push(ValueLine {
                            file,
                            value: start + value_start..start + value_end,
                        });
                    }
                }
                start += line.len();
            }
        }
        assert!(lines.len() > 300, "only {} value lines found", lines.len());
        lines
    })
}

/// Every key written in the bundled files (last segment), for insertions and duplicates.
fn known_keys() -> &'static [String] {
    static KEYS: OnceLock<Vec<String>> = OnceLock::new();
    KEYS.get_or_init(|| {
        let mut keys: Vec<String> = value_lines()
            .iter()
            .filter_map(|l| {
                let text = library_texts()[l.file];
                let line_start = text[..l.value.start].rfind('\n').map_or(0, |i| i + 1);
                text[line_start..l.value.start]
                    .split(" = ")
                    .next()
                    .map(|k| k.trim().to_owned())
            })
            .collect();
        keys.sort();
        keys.dedup();
        keys
    })
}

/// A TOML basic string holding `s`, every character escaped as TOML requires.
fn toml_string(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if c.is_control() => out.push_str(&format!("\\u{:04X}", u32::from(c))),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// Fixed hostile values, written as TOML value text (some of them not valid TOML at all).
const HOSTILE: &[&str] = &[
    // Huge, tiny and boundary numbers.
    "1e308",
    "-1e308",
    "1e309",
    "5e-324",
    "1e-400",
    "9223372036854775807",
    "-9223372036854775808",
    "9223372036854775808",
    "99999999999999999999999999",
    "18446744073709551615",
    "4294967295",
    "4294967296",
    "65536",
    "0x7fffffffffffffff",
    "0o777",
    "0b1111",
    "1_000_000_000",
    "0",
    "-0",
    "-0.0",
    "+0.0",
    // NaN and infinity, as TOML and as strings.
    "nan",
    "+nan",
    "-nan",
    "inf",
    "+inf",
    "-inf",
    "\"nan\"",
    "\"inf\"",
    "\"-inf\"",
    "\"1e999\"",
    // Negative sizes.
    "-1",
    "-256",
    "-1e9",
    "-0.000001",
    // Wrong types.
    "true",
    "false",
    "\"text\"",
    "''",
    "[]",
    "{}",
    "[1, \"a\", true]",
    "[[1], [2]]",
    "{ x = 1 }",
    "{ kind = \"noise\" }",
    "1979-05-27T07:32:00Z",
    "1979-05-27",
    "07:32:00",
    "[\"Trachea\", \"Trachea\", \"Trachea\"]",
    "[0.1, 0.1, 0.1, 0.1]",
    "[1, 0, 0, 1]",
    "[-1e308, 1e308, nan, inf]",
    // Unicode and odd strings.
    "\"\"",
    "\" \"",
    "\"ünïcødé\"",
    "\"\u{202e}evil\"",
    "\"\u{200b}\"",
    "\"😀😀😀\"",
    "\"\\u0000\"",
    "\"\\uD800\"",
    "\"\\U0010FFFF\"",
    "\"a\\nb\"",
    "\"\"\"multi\nline\"\"\"",
    "'''raw\\string'''",
    // Path traversal, in every field (only `output.subdir` and `airway.path` are paths).
    "\"../../etc\"",
    "\"../../etc/passwd\"",
    "\"/etc/passwd\"",
    "\"/\"",
    "\"//server/share\"",
    "\"..\"",
    "\".\"",
    "\"./../x\"",
    "\"a/../../b\"",
    "\"..\\\\..\\\\windows\"",
    "\"C:\\\\Windows\"",
    "\"c:x\"",
    "\"~/x\"",
    "\"~root\"",
    "\"%2e%2e/x\"",
    "\"\\u002e\\u002e/x\"",
    "\"a/\\u0000/b\"",
    "\"sets/run-1\"",
    // Broken syntax.
    "",
    "=",
    "[",
    "]",
    "{",
    "\"unterminated",
    "1 2",
    "[1,,2]",
    "{ a = 1, }",
];

/// A hostile value: a fixed one, a generated number or string, or deep nesting.
fn hostile_value() -> impl Strategy<Value = String> {
    prop_oneof![
        1 => prop::sample::select(HOSTILE).prop_map(str::to_owned),
        1 => any::<f64>().prop_map(|f| if f.is_nan() {
            "nan".to_owned()
        } else if f.is_infinite() {
            if f > 0.0 { "inf".to_owned() } else { "-inf".to_owned() }
        } else {
            format!("{f:?}")
        }),
        1 => any::<i64>().prop_map(|i| i.to_string()),
        1 => any::<u64>().prop_map(|i| i.to_string()),
        1 => any::<String>().prop_map(|s| toml_string(&s)),
        1 => (1_usize..20_000).prop_map(|n| toml_string(&"a".repeat(n))),
        1 => (1_usize..10_000).prop_map(|n| toml_string(&"../".repeat(n))),
        1 => (1_usize..4_000).prop_map(|d| format!("{}{}", "[".repeat(d), "]".repeat(d))),
        1 => (1_usize..4_000).prop_map(|d| format!("{}1{}", "[".repeat(d), "]".repeat(d))),
        1 => (1_usize..2_000).prop_map(|d| format!("{}1{}", "{ a = ".repeat(d), " }".repeat(d))),
        1 => (1_usize..4_000).prop_map(|d| "[".repeat(d)),
    ]
}

/// A key to insert: a known key (so a duplicate, or a key in the wrong table), an arbitrary
/// identifier, a quoted key with odd characters, a dotted key, or a table header.
fn inserted_line() -> impl Strategy<Value = String> {
    let key = prop_oneof![
        3 => (0..known_keys().len()).prop_map(|i| known_keys()[i].clone()),
        1 => "[A-Za-z_][A-Za-z0-9_-]{0,20}",
        1 => any::<String>().prop_map(|s| toml_string(&s)),
        1 => "[a-z]{1,8}(\\.[a-z]{1,8}){1,6}",
        1 => (1_usize..3_000).prop_map(|d| vec!["a"; d].join(".")),
    ];
    prop_oneof![
        6 => (key, hostile_value()).prop_map(|(k, v)| format!("{k} = {v}\n")),
        1 => prop::sample::select(&[
            "[scenario]", "[airway]", "[camera]", "[flight]", "[flight.breathing]",
            "[[flight.pauses]]", "[[flight.withdrawals]]", "[[flight.wall_events]]",
            "[[artifacts]]", "[render]", "[output]", "[cues]", "[cues.depth]", "[tracker]",
            "[expect]", "[[scenario]]", "[[render]]", "[schema]", "[artifacts]",
        ][..]).prop_map(|h| format!("{h}\n")),
        1 => "\\[[a-z_.]{1,30}\\]\n",
        1 => (1_usize..3_000).prop_map(|d| format!("[{}]\n", vec!["a"; d].join("."))),
    ]
}

/// Where a line may be inserted in `text`: the start of one of its lines, by index modulo the
/// number of lines.
fn line_start(text: &str, i: usize) -> usize {
    let starts: Vec<usize> = std::iter::once(0)
        .chain(text.match_indices('\n').map(|(at, _)| at + 1))
        .collect();
    starts[i % starts.len()]
}

/// TOML-ish fragments, for token soup that gets past the tokenizer more often than random text.
const TOKENS: &[&str] = &[
    "schema",
    " = ",
    "1",
    "\n",
    "[",
    "]",
    "[[",
    "]]",
    "scenario",
    "flight",
    "artifacts",
    "output",
    "render",
    "airway",
    "camera",
    "name",
    "seed",
    "kind",
    "route",
    "subdir",
    "path",
    "\"route\"",
    "\"../x\"",
    "\"Trachea\"",
    "duration_s",
    "4.0",
    "nan",
    "-1",
    ".",
    ",",
    "{",
    "}",
    "\"",
    "'",
    "#",
    " ",
    "\t",
    "\r\n",
    "true",
    "1e400",
    "=",
    "é",
    "\\",
    "\"\"\"",
    "'''",
];

#[test]
fn every_truncation_of_every_library_file() {
    let mut failures = Vec::new();
    let mut inputs = 0;
    for text in library_texts() {
        for (i, _) in text.char_indices() {
            inputs += 1;
            if let Err(e) = check_text(&text[..i]) {
                failures.push(format!("cut at byte {i}: {e}"));
            }
        }
    }
    assert!(inputs >= MIN_TRUNCATIONS, "only {inputs} truncations");
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn every_single_character_deletion_of_every_library_file() {
    let mut failures = Vec::new();
    let mut inputs = 0;
    for text in library_texts() {
        let mut in_comment_line = false;
        for (i, c) in text.char_indices() {
            if i == 0 || text.as_bytes()[i - 1] == b'\n' {
                in_comment_line = text[i..].trim_start_matches([' ', '\t']).starts_with('#');
            }
            if in_comment_line && c != '\n' {
                continue;
            }
            inputs += 1;
            let edited = format!("{}{}", &text[..i], &text[i + c.len_utf8()..]);
            if let Err(e) = check_text(&edited) {
                failures.push(format!("deleted the character at byte {i}: {e}"));
            }
        }
    }
    assert!(inputs >= MIN_DELETIONS, "only {inputs} deletions");
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

proptest! {
    #![proptest_config(config(CASES_ARBITRARY_TEXT))]
    #[test]
    fn arbitrary_text(text in any::<String>()) {
        prop_check(&text)?;
        // The same text after a valid header, so that it reaches the later steps more often.
        prop_check(&format!("schema = 1\n{text}"))?;
    }
}

proptest! {
    #![proptest_config(config(CASES_TOKEN_SOUP))]
    #[test]
    fn token_soup(tokens in prop::collection::vec(prop::sample::select(TOKENS), 0..120)) {
        prop_check(&tokens.concat())?;
    }
}

proptest! {
    #![proptest_config(config(CASES_ARBITRARY_BYTES))]
    #[test]
    fn arbitrary_bytes_through_load(
        short in prop::collection::vec(any::<u8>(), 0..64),
        long_seed in any::<u64>(),
        long_len in 0_usize..4_000,
        prefix in 0_usize..64,
    ) {
        // Long inputs come from a seed (a vector strategy of thousands of bytes is slow to
        // draw); short ones from a vector, which proptest can shrink.
        let bytes = if prefix % 3 == 0 { short } else { expand(long_seed, long_len) };
        // Half of the inputs start like a real file, so that bad bytes come after good text.
        let mut content = cut(library_text(prefix), prefix * 97).as_bytes().to_vec();
        if prefix % 2 == 0 {
            content.clear();
        }
        content.extend_from_slice(&bytes);
        let dir = scratch_dir();
        // A new file for every case: rewriting one file in place makes some file systems
        // (ext4's auto_da_alloc) flush it to disk on every close, which is slow.
        static CASE: AtomicUsize = AtomicUsize::new(0);
        let path = dir.join(format!("case-{}.toml", CASE.fetch_add(1, Ordering::Relaxed)));
        std::fs::write(&path, &content).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let shown = path.display().to_string();
        let outcome = catch_unwind(|| load(&path).map(|_| ()));
        std::fs::remove_file(&path).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let Ok(result) = outcome else {
            return Err(TestCaseError::fail(format!("load panicked on {content:?}")));
        };
        if let Err(err) = result {
            let msg = err.to_string();
            prop_assert!(msg.ends_with(&shown), "{}", msg);
            if let Some(text) = std::str::from_utf8(&content).ok().filter(|_| err.location().is_some()) {
                check_error(&err, text, &shown).map_err(TestCaseError::fail)?;
            } else {
                // Refused before parsing (not UTF-8): an I/O error that says why.
                prop_assert!(matches!(err, ScenarioError::Io { .. }), "{}", msg);
            }
        }
    }
}

/// `len` pseudo-random bytes from `seed` (SplitMix64).
fn expand(seed: u64, len: usize) -> Vec<u8> {
    let mut state = seed;
    let mut bytes = Vec::with_capacity(len + 8);
    while bytes.len() < len {
        state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        bytes.extend_from_slice(&(z ^ (z >> 31)).to_le_bytes());
    }
    bytes.truncate(len);
    bytes
}

/// A folder of this test process for the files `load` reads.
fn scratch_dir() -> &'static std::path::Path {
    static DIR: OnceLock<std::path::PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("bronchosim-fuzz-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("scratch folder");
        dir
    })
}

proptest! {
    #![proptest_config(config(CASES_RANDOM_CUTS))]
    #[test]
    fn random_cuts_of_library_files(file in 0_usize..64, at in any::<usize>(), tail in "\\PC{0,8}") {
        let text = cut(library_text(file), at);
        prop_check(text)?;
        // A cut followed by a few characters: an unfinished edit.
        prop_check(&format!("{text}{tail}"))?;
    }
}

proptest! {
    #![proptest_config(config(CASES_BYTE_EDITS))]
    #[test]
    fn random_byte_edits_of_library_files(
        file in 0_usize..64,
        edits in prop::collection::vec((any::<usize>(), any::<u8>(), 0_u8..3), 1..6),
    ) {
        let mut bytes = library_text(file).as_bytes().to_vec();
        for (at, byte, op) in edits {
            let at = at % (bytes.len() + 1);
            match op {
                0 => bytes.insert(at, byte),
                1 if at < bytes.len() => bytes[at] = byte,
                _ if at < bytes.len() => {
                    bytes.remove(at);
                }
                _ => {}
            }
        }
        // `from_str` takes text: an edit that breaks UTF-8 becomes U+FFFD, as a reader would.
        prop_check(&String::from_utf8_lossy(&bytes))?;
    }
}

proptest! {
    #![proptest_config(config(CASES_HOSTILE_VALUES))]
    #[test]
    fn hostile_values_in_library_files(line in any::<prop::sample::Index>(), value in hostile_value()) {
        let line = line.get(value_lines());
        let text = library_texts()[line.file];
        let edited = format!("{}{value}{}", &text[..line.value.start], &text[line.value.end..]);
        prop_check(&edited)?;
    }
}

proptest! {
    #![proptest_config(config(CASES_KEY_INSERTIONS))]
    #[test]
    fn random_key_insertions(
        file in 0_usize..64,
        inserts in prop::collection::vec((any::<usize>(), inserted_line()), 1..4),
    ) {
        let mut text = library_text(file).to_owned();
        for (at, line) in inserts {
            let at = line_start(&text, at);
            text.insert_str(at, &line);
        }
        prop_check(&text)?;
    }
}

#[test]
fn every_fixed_hostile_value_in_every_value_line() {
    let mut failures = Vec::new();
    let mut inputs = 0;
    for line in value_lines() {
        let text = library_texts()[line.file];
        for value in HOSTILE {
            inputs += 1;
            let edited = format!(
                "{}{value}{}",
                &text[..line.value.start],
                &text[line.value.end..]
            );
            if let Err(e) = check_text(&edited) {
                failures.push(format!("{value} at byte {}: {e}", line.value.start));
            }
        }
    }
    assert!(
        inputs >= MIN_FIXED_HOSTILE,
        "only {inputs} fixed hostile values"
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// A value that is a number: its byte range in its file, and the number.
type NumericValue = (std::ops::Range<usize>, f64);

/// The value lines whose value is a number, by file.
fn numeric_lines() -> &'static [Vec<NumericValue>] {
    static LINES: OnceLock<Vec<Vec<NumericValue>>> = OnceLock::new();
    LINES.get_or_init(|| {
        let mut by_file = vec![Vec::new(); library_texts().len()];
        for line in value_lines() {
            let text = &library_texts()[line.file][line.value.clone()];
            let parsed = toml::from_str::<toml::Table>(&format!("v = {text}"));
            let number = match parsed.ok().and_then(|t| t.get("v").cloned()) {
                Some(toml::Value::Integer(i)) => i as f64,
                Some(toml::Value::Float(f)) => f,
                _ => continue,
            };
            by_file[line.file].push((line.value.clone(), number));
        }
        by_file
    })
}

proptest! {
    #![proptest_config(config(CASES_NUMERIC_PERTURBATIONS))]
    #[test]
    fn numeric_perturbations_of_library_files(
        file in 0_usize..64,
        edits in prop::collection::vec((any::<prop::sample::Index>(), -3.0_f64..3.0, 0_u8..4), 1..4),
    ) {
        let file = file % library_texts().len();
        let lines = &numeric_lines()[file];
        prop_assume!(!lines.is_empty());
        // The new number of each chosen line, the last edit of a line winning.
        let mut new: Vec<(std::ops::Range<usize>, String)> = Vec::new();
        for (index, factor, how) in edits {
            let (range, old) = index.get(lines).clone();
            let value = match how {
                0 => old * factor,
                1 => old + factor,
                2 => (old * factor).round(),
                _ => old * 10_f64.powf(factor * 3.0),
            };
            let text = if how == 2 { format!("{}", value as i64) } else { format!("{value:?}") };
            new.retain(|(r, _)| *r != range);
            new.push((range, text));
        }
        new.sort_by_key(|(r, _)| std::cmp::Reverse(r.start));
        let mut text = library_texts()[file].to_owned();
        for (range, value) in new {
            text.replace_range(range, &value);
        }
        prop_check(&text)?;
    }
}

#[test]
fn duplicate_keys_are_refused_where_they_are() {
    // Every value line of every file written twice: a TOML syntax error at the second one.
    for line in value_lines() {
        let text = library_texts()[line.file];
        let line_start = text[..line.value.start].rfind('\n').map_or(0, |i| i + 1);
        let line_end = text[line.value.start..]
            .find('\n')
            .map_or(text.len(), |i| line.value.start + i + 1);
        let whole = &text[line_start..line_end];
        let edited = format!("{}{whole}{}", &text[..line_end], &text[line_end..]);
        let err = from_str(&edited, FILE).expect_err("a duplicate key is refused");
        check_error(&err, &edited, FILE).unwrap_or_else(|e| panic!("{e}"));
        let dup_line = edited[..line_end].matches('\n').count() + 1;
        let at = err.location().expect("located");
        assert_eq!(at.line, dup_line, "{err}\n{edited}");
    }
}

/// A minimal valid scenario without an `[output]` section.
const BASE: &str = "schema = 1\n\n[scenario]\nname = \"t\"\nseed = 7\n\n[flight]\nkind = \"route\"\n\
                    route = [\"Trachea\", \"RMB\"]\nduration_s = 4.0\n";

/// Pieces of paths and names: ordinary names, traversal, separators, drive letters, Windows
/// device names and name-dropping, control characters, lookalikes of `/` and `.`.
const PATH_PARTS: &[&str] = &[
    "a", "run-1", "sets", ".", "..", "...", ".. ", "a.", "a ", "/", "//", "\\", "~", ":", "C:",
    "NUL", "con.txt", "COM1", "lpt3.x", " ", "\u{0}", "\n", "\t", "é", "\u{2215}", "\u{ff0e}",
    "%2e%2e", "\u{202e}", "😀",
];

/// Whether `dir` (a dataset folder joined onto `out`) stays inside `out` on every system: below
/// it, with only plain folder names that no system rewrites.
fn stays_inside(dir: &Path, out: &Path) -> bool {
    let Ok(rest) = dir.strip_prefix(out) else {
        return false;
    };
    rest.components().all(|c| match c {
        Component::Normal(name) => {
            let name = name.to_string_lossy();
            !name.contains(['\\', ':', '/'])
                && !name.ends_with(['.', ' '])
                && !name.chars().any(char::is_control)
        }
        _ => false,
    })
}

proptest! {
    #![proptest_config(config(CASES_OUTPUT_PATHS))]
    #[test]
    fn output_subdir_never_leaves_the_output_folder(
        parts in prop::collection::vec(prop::sample::select(PATH_PARTS), 0..8),
    ) {
        let subdir = parts.concat();
        let text = format!("{BASE}\n[output]\nsubdir = {}\n", toml_string(&subdir));
        match from_str(&text, FILE) {
            Ok(scenario) => {
                let out = Path::new("/data/out");
                let dir = scenario.output.dataset_dir(out).map_err(TestCaseError::fail)?;
                prop_assert!(stays_inside(&dir, out), "{:?} -> {:?}", subdir, dir);
            }
            Err(err) => {
                check_error(&err, &text, FILE).map_err(TestCaseError::fail)?;
                prop_assert_eq!(err.field(), Some("output.subdir"), "{}", err);
                let unsafe_path = matches!(
                    &err,
                    ScenarioError::Field { problem: Problem::UnsafePath { .. }, .. }
                );
                prop_assert!(unsafe_path, "{}", err);
                prop_assert_eq!(err.location().map(|at| at.line), Some(13), "{}", err);
            }
        }
    }
}

proptest! {
    #![proptest_config(config(CASES_NAMES))]
    #[test]
    fn scenario_names_are_single_safe_file_names(
        parts in prop::collection::vec(prop::sample::select(PATH_PARTS), 0..5),
    ) {
        let name = parts.concat();
        let text = BASE.replace("name = \"t\"", &format!("name = {}", toml_string(&name)));
        match from_str(&text, FILE) {
            Ok(scenario) => {
                // A name may become a file or folder name in reports: one plain part.
                let out = Path::new("/data/out");
                prop_assert_eq!(Path::new(&name).components().count(), 1, "{:?}", name);
                prop_assert!(stays_inside(&out.join(&scenario.scenario.name), out), "{:?}", name);
                prop_assert!(!name.starts_with('.'), "{:?}", name);
            }
            Err(err) => {
                check_error(&err, &text, FILE).map_err(TestCaseError::fail)?;
                prop_assert_eq!(err.field(), Some("scenario.name"), "{}", err);
            }
        }
    }
}
