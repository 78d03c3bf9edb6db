//! `airway.json`: the bronchial tree as a person, a script or another tool reads it.
//!
//! ```text
//! {
//!   "schema": "bronchosim.airway/1",
//!   "seed": 7,
//!   "params": { ...TreeParams, one field per line... },
//!   "branches": [
//!     {"id":0,"name":"Trachea","parent":null,"children":[1,2],"generation":0,
//!      "horsfield_order":12,"lobe":null,"points_mm":[[x,y,z],...],"radii_mm":[...]},
//!     ...one branch per line...
//!   ]
//! }
//! ```
//!
//! Keys come in this fixed order; numbers are f32 written in the shortest text that reads back
//! to the same f32, so a save/load round trip is exact. Coordinates are LPS world millimetres.
//! Reading checks the schema string first, then types (errors name the JSON path of the field),
//! then the tree's invariants (ids, parent/children agreement, lengths, finite values).

use std::path::Path;

use glam::Vec3;
use serde::{Deserialize, Serialize};

use super::{AirwayError, validate};
use crate::anatomy::{AirwayTree, AnatomyError, Branch, BranchId, Lobe, TreeParams};

/// The file's name inside an airway folder.
pub const FILE_NAME: &str = "airway.json";

/// The `schema` value this version writes and reads.
pub const SCHEMA: &str = "bronchosim.airway/1";

/// One branch as written.
#[derive(Serialize)]
struct BranchOut<'a> {
    id: BranchId,
    name: Option<&'a str>,
    parent: Option<BranchId>,
    children: &'a [BranchId],
    generation: u32,
    horsfield_order: u32,
    lobe: Option<&'static str>,
    points_mm: &'a [Vec3],
    radii_mm: &'a [f32],
}

/// The whole file as read; unknown keys are errors so that typos do not pass silently.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileIn {
    #[expect(dead_code, reason = "checked by the schema probe before this pass")]
    schema: String,
    seed: u64,
    params: TreeParams,
    branches: Vec<BranchIn>,
}

/// One branch as read.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct BranchIn {
    id: BranchId,
    name: Option<String>,
    parent: Option<BranchId>,
    children: Vec<BranchId>,
    generation: u32,
    horsfield_order: u32,
    lobe: Option<Lobe>,
    points_mm: Vec<[f32; 3]>,
    radii_mm: Vec<f32>,
}

/// First pass: only the schema string, so that a file of another schema is reported as such
/// rather than as a confusing type error in some later field.
#[derive(Deserialize)]
struct SchemaProbe {
    schema: Option<serde_json::Value>,
}

/// Serialises a value that cannot fail to serialise (plain structs, no maps with non-string
/// keys, finite floats checked by [`super::Airway::new`]).
fn push_json<T: Serialize + ?Sized>(out: &mut Vec<u8>, value: &T) {
    serde_json::to_writer(&mut *out, value)
        .expect("plain structs of numbers and strings always serialise to JSON");
}

/// The bytes of `airway.json` for a validated tree. Deterministic: the same tree always gives
/// the same bytes.
pub fn encode(tree: &AirwayTree) -> Vec<u8> {
    let mut out = Vec::with_capacity(256 + tree.branches.len() * 256);
    out.extend_from_slice(b"{\n  \"schema\": ");
    push_json(&mut out, SCHEMA);
    out.extend_from_slice(b",\n  \"seed\": ");
    push_json(&mut out, &tree.seed);
    out.extend_from_slice(b",\n  \"params\": ");
    let mut params = Vec::new();
    let formatter = serde_json::ser::PrettyFormatter::with_indent(b"  ");
    let mut ser = serde_json::Serializer::with_formatter(&mut params, formatter);
    tree.params
        .serialize(&mut ser)
        .expect("TreeParams is a flat struct of numbers and always serialises");
    // Indent the pretty-printed params one level; they hold no strings, so no newline is quoted.
    for &byte in &params {
        out.push(byte);
        if byte == b'\n' {
            out.extend_from_slice(b"  ");
        }
    }
    out.extend_from_slice(b",\n  \"branches\": [");
    for (i, b) in tree.branches.iter().enumerate() {
        out.extend_from_slice(if i == 0 { b"\n    " } else { b",\n    " });
        push_json(
            &mut out,
            &BranchOut {
                id: b.id,
                name: b.name.as_deref(),
                parent: b.parent,
                children: &b.children,
                generation: b.generation,
                horsfield_order: b.horsfield_order,
                lobe: b.lobe.map(Lobe::as_str),
                points_mm: &b.points_mm,
                radii_mm: &b.radii_mm,
            },
        );
    }
    out.extend_from_slice(b"\n  ]\n}\n");
    out
}

/// The JSON error for a field path and a parser error.
fn json_error(field: String, err: &serde_json::Error, path: &Path) -> AirwayError {
    AirwayError::Json {
        field: if field.is_empty() {
            ".".to_owned()
        } else {
            field
        },
        message: err.to_string(),
        path: path.to_path_buf(),
    }
}

/// Reads `airway.json` bytes (`path` is only for messages) into a validated tree.
pub fn decode(bytes: &[u8], path: &Path) -> Result<AirwayTree, AirwayError> {
    let probe: SchemaProbe =
        serde_json::from_slice(bytes).map_err(|e| json_error(String::new(), &e, path))?;
    match probe.schema {
        Some(serde_json::Value::String(s)) if s == SCHEMA => {}
        Some(serde_json::Value::String(s)) => {
            return Err(AirwayError::Schema {
                found: s,
                expected: SCHEMA,
                path: path.to_path_buf(),
            });
        }
        Some(other) => {
            return Err(AirwayError::InvalidField {
                field: "schema".to_owned(),
                reason: format!("is {other}; it must be the string \"{SCHEMA}\""),
                path: path.to_path_buf(),
            });
        }
        None => {
            return Err(AirwayError::InvalidField {
                field: "schema".to_owned(),
                reason: format!("is missing; it must be the string \"{SCHEMA}\""),
                path: path.to_path_buf(),
            });
        }
    }
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let file: FileIn = serde_path_to_error::deserialize(&mut de)
        .map_err(|e| json_error(e.path().to_string(), e.inner(), path))?;
    de.end().map_err(|e| json_error(String::new(), &e, path))?;
    let tree = AirwayTree {
        seed: file.seed,
        params: file.params,
        branches: file
            .branches
            .into_iter()
            .map(|b| Branch {
                id: b.id,
                name: b.name,
                parent: b.parent,
                children: b.children,
                generation: b.generation,
                horsfield_order: b.horsfield_order,
                lobe: b.lobe,
                points_mm: b.points_mm.into_iter().map(Vec3::from_array).collect(),
                radii_mm: b.radii_mm,
            })
            .collect(),
    };
    validate::tree(&tree).map_err(|issue| issue.into_file_error(path))?;
    // The same ranges `grow` and the scenario's `[airway]` use: a file is no excuse for
    // parameters no tree could have been grown with.
    tree.params.validate().map_err(|e| match e {
        AnatomyError::InvalidParam {
            field,
            value,
            allowed,
        } => AirwayError::InvalidField {
            field: format!("params.{field}"),
            reason: format!("is {value}; allowed {allowed}"),
            path: path.to_path_buf(),
        },
        other => AirwayError::InvalidField {
            field: "params".to_owned(),
            reason: other.to_string(),
            path: path.to_path_buf(),
        },
    })?;
    Ok(tree)
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use rand::Rng;

    use super::*;
    use crate::airway::fixtures::{random_tree, small_tree};
    use crate::seed::stream;

    fn path() -> PathBuf {
        PathBuf::from("/data/p7/airway.json")
    }

    fn decode_str(text: &str) -> Result<AirwayTree, AirwayError> {
        decode(text.as_bytes(), &path())
    }

    #[test]
    fn any_finite_f32_round_trips_exactly() {
        // Shortest round-trip text, parsed back through f64 to f32, must give the same bits:
        // random bit patterns cover subnormals, extremes and every exponent.
        let mut tree = small_tree();
        let mut rng = stream(1, "test.airway.json.f32", 0);
        let mut draw = || loop {
            let v = f32::from_bits(rng.random());
            if v.is_finite() {
                return v;
            }
        };
        for b in &mut tree.branches {
            for p in &mut b.points_mm {
                *p = Vec3::new(draw(), draw(), draw());
            }
            for r in &mut b.radii_mm {
                *r = draw().abs().max(f32::MIN_POSITIVE);
            }
        }
        for _ in 0..200 {
            for b in &mut tree.branches {
                for p in &mut b.points_mm {
                    *p = Vec3::new(draw(), draw(), draw());
                }
            }
            let back = decode(&encode(&tree), &path()).expect("round trip");
            assert_eq!(back, tree);
        }
    }

    #[test]
    fn layout_has_fixed_key_order_and_one_branch_per_line() {
        let text = String::from_utf8(encode(&small_tree())).expect("utf-8");
        let first: Vec<&str> = text.lines().take(4).collect();
        assert_eq!(
            first[..3],
            [
                "{",
                "  \"schema\": \"bronchosim.airway/1\",",
                "  \"seed\": 42,"
            ]
        );
        assert_eq!(first[3], "  \"params\": {");
        let line = text
            .lines()
            .find(|l| l.contains("\"id\":3"))
            .expect("branch 3 line");
        let keys = [
            "\"id\"",
            "\"name\"",
            "\"parent\"",
            "\"children\"",
            "\"generation\"",
            "\"horsfield_order\"",
            "\"lobe\"",
            "\"points_mm\"",
            "\"radii_mm\"",
        ];
        let positions: Vec<usize> = keys.iter().map(|k| line.find(k).expect(k)).collect();
        assert!(positions.windows(2).all(|w| w[0] < w[1]), "{line}");
        assert!(
            line.contains("\"name\":\"LUL\",\"parent\":2,\"children\":[]"),
            "{line}"
        );
        assert!(
            line.contains("\"lobe\":\"LUL\",\"points_mm\":[[40.0,5.0,-30.0],[52.0,0.0,-10.0]]")
        );
        // The unnamed lobe-less trachea-level fields are null.
        assert!(text.contains("{\"id\":0,\"name\":\"Trachea\",\"parent\":null,"));
        let value: serde_json::Value = serde_json::from_str(&text).expect("valid JSON");
        assert_eq!(value["branches"][4]["name"], serde_json::Value::Null);
        assert_eq!(value["params"]["min_diameter_mm"], 2.0);
    }

    #[test]
    fn wrong_schema_and_missing_schema_are_reported() {
        let text = String::from_utf8(encode(&small_tree())).expect("utf-8");
        let other = text.replace(SCHEMA, "bronchosim.airway/9");
        match decode_str(&other) {
            Err(AirwayError::Schema { found, .. }) => assert_eq!(found, "bronchosim.airway/9"),
            other => panic!("expected Schema, got {other:?}"),
        }
        let err = decode_str("{\"seed\": 1}").expect_err("no schema");
        assert!(matches!(&err, AirwayError::InvalidField { field, .. } if field == "schema"));
        let err = decode_str("{\"schema\": 1}").expect_err("schema not a string");
        assert!(matches!(&err, AirwayError::InvalidField { field, .. } if field == "schema"));
        assert!(err.to_string().ends_with("/data/p7/airway.json"), "{err}");
    }

    #[test]
    fn type_errors_name_the_json_path() {
        let text = String::from_utf8(encode(&small_tree())).expect("utf-8");
        let cases = [
            (
                "\"radii_mm\":[4.5,4.2]",
                "\"radii_mm\":[4.5,\"x\"]",
                "branches[3].radii_mm[1]",
            ),
            ("\"lobe\":\"LUL\"", "\"lobe\":\"XYZ\"", "branches[3].lobe"),
            ("[52.0,0.0,-10.0]", "[52.0,0.0]", "branches[3].points_mm[1]"),
            (
                "\"generation\":2,\"horsfield_order\":1,\"lobe\":\"LUL\"",
                "\"generation\":-2,\"horsfield_order\":1,\"lobe\":\"LUL\"",
                "branches[3].generation",
            ),
            ("\"seed\": 42", "\"seed\": \"42\"", "seed"),
            ("\"id\":3,", "\"id\":3,\"colour\":1,", "branches[3].colour"),
            (
                "[52.0,0.0,-10.0]",
                "[52.0,0.0,1e39]",
                "branches[3].points_mm[1][2]",
            ),
        ];
        for (from, to, field) in cases {
            assert!(text.contains(from), "fixture text lacks {from}");
            let bad = text.replacen(from, to, 1);
            match decode_str(&bad) {
                Err(AirwayError::Json { field: f, .. }) => assert_eq!(f, field, "{to}"),
                other => panic!("{to}: expected Json error, got {other:?}"),
            }
        }
        let err = decode_str(&format!("{text} trailing")).expect_err("trailing text");
        assert!(matches!(err, AirwayError::Json { .. }));
        let err = decode_str(&text[..text.len() / 2]).expect_err("truncated");
        assert!(err.to_string().contains("EOF"), "{err}");
    }

    #[test]
    fn structural_errors_name_the_field_and_file() {
        let text = String::from_utf8(encode(&small_tree())).expect("utf-8");
        let cases = [
            ("\"id\":3,", "\"id\":5,", "branches[3].id"),
            (
                "\"children\":[3,4]",
                "\"children\":[4,3,3]",
                "branches[2].children[2]",
            ),
            (
                "\"radii_mm\":[4.5,4.2]",
                "\"radii_mm\":[4.5]",
                "branches[3].radii_mm",
            ),
            (
                "\"radii_mm\":[4.5,4.2]",
                "\"radii_mm\":[4.5,0.0]",
                "branches[3].radii_mm[1]",
            ),
            // A second "RMB" would make routes and landmarks ambiguous.
            ("\"name\":\"LUL\"", "\"name\":\"RMB\"", "branches[3].name"),
            // Parameters no tree can be grown with.
            ("\"scale\": 1.0", "\"scale\": 99", "params.scale"),
        ];
        for (from, to, field) in cases {
            assert!(text.contains(from), "fixture text lacks {from}");
            let bad = text.replacen(from, to, 1);
            match decode_str(&bad) {
                Err(AirwayError::InvalidField {
                    field: f, path: p, ..
                }) => {
                    assert_eq!(f, field, "{to}");
                    assert_eq!(p, path());
                }
                other => panic!("{to}: expected InvalidField, got {other:?}"),
            }
        }
        let duplicate = text.replacen("\"name\":\"LUL\"", "\"name\":\"RMB\"", 1);
        let msg = decode_str(&duplicate).expect_err("duplicate").to_string();
        assert!(
            msg.contains("\"RMB\", the name of branch 1 too") && msg.contains("branch 3"),
            "{msg}"
        );
        let scale = text.replacen("\"scale\": 1.0", "\"scale\": 99", 1);
        let msg = decode_str(&scale).expect_err("scale").to_string();
        assert!(msg.contains("is 99; allowed 0.6 to 1.3"), "{msg}");
    }

    #[test]
    fn large_trees_round_trip() {
        let tree = random_tree(8, 3000);
        assert_eq!(decode(&encode(&tree), &path()).expect("round trip"), tree);
    }
}
