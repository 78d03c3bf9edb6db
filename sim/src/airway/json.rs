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
use crate::anatomy::{AirwayTree, Branch, BranchId, Lobe, TreeParams};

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
        field: if field.is_empty() { ".".to_owned() } else { field },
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
    Ok(tree)
}
