//! `airway.ply`: the lumen mesh as binary little-endian PLY in LPS world millimetres, what 3D
//! Slicer, trimesh, plyfile, MeshLab and Open3D open.
//!
//! Layout written (and required when reading, in any property order and any numeric type that
//! holds the values):
//!
//! ```text
//! element vertex N: float x y z, float nx ny nz, uint branch, float along_mm, float around_rad
//! element face M:   list uchar uint vertex_indices (triangles only)
//! ```
//!
//! The reader parses any binary little-endian PLY header, skips elements and properties it does
//! not need, and checks every length against the bytes present, so truncated or garbled files
//! give errors, never panics or huge allocations.

use std::path::Path;

use glam::Vec3;

use super::AirwayError;
use crate::mesh::TriMesh;

/// The file's name inside an airway folder.
pub const FILE_NAME: &str = "airway.ply";

/// The longest header the reader accepts; ours is under 1 KiB.
const MAX_HEADER_BYTES: usize = 64 * 1024;

/// The header written before the binary body (counts are filled in).
fn header(vertex_count: usize, face_count: usize) -> String {
    format!(
        "ply\n\
         format binary_little_endian 1.0\n\
         comment bronchosim airway lumen mesh\n\
         comment frame LPS world: x patient left, y posterior, z superior; origin main carina\n\
         comment units millimetres (x y z, along_mm); radians (around_rad)\n\
         comment normals are unit length and point out of the lumen into the wall\n\
         comment branch = branch id in airway.json; along_mm = arc length along that branch's centerline; around_rad = angle around it in [0, 2pi)\n\
         element vertex {vertex_count}\n\
         property float x\n\
         property float y\n\
         property float z\n\
         property float nx\n\
         property float ny\n\
         property float nz\n\
         property uint branch\n\
         property float along_mm\n\
         property float around_rad\n\
         element face {face_count}\n\
         property list uchar uint vertex_indices\n\
         end_header\n"
    )
}

/// The bytes of `airway.ply` for a validated mesh. Deterministic.
pub fn encode(mesh: &TriMesh) -> Vec<u8> {
    let head = header(mesh.vertex_count(), mesh.triangle_count());
    let mut out =
        Vec::with_capacity(head.len() + mesh.vertex_count() * 36 + mesh.triangle_count() * 13);
    out.extend_from_slice(head.as_bytes());
    for i in 0..mesh.vertex_count() {
        let p = mesh.positions_mm[i];
        let n = mesh.normals[i];
        let [along_mm, around_rad] = mesh.surface_coords[i];
        for v in [p.x, p.y, p.z, n.x, n.y, n.z] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(&mesh.branch_ids[i].to_le_bytes());
        out.extend_from_slice(&along_mm.to_le_bytes());
        out.extend_from_slice(&around_rad.to_le_bytes());
    }
    for tri in &mesh.triangles {
        out.push(3);
        for v in tri {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

/// A PLY scalar type.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    /// Decodes one value from exactly `size()` bytes. Every type converts to f64 exactly.
    fn decode(self, b: &[u8]) -> f64 {
        let a2 = || [b[0], b[1]];
        let a4 = || [b[0], b[1], b[2], b[3]];
        match self {
            Self::I8 => f64::from(b[0] as i8),
            Self::U8 => f64::from(b[0]),
            Self::I16 => f64::from(i16::from_le_bytes(a2())),
            Self::U16 => f64::from(u16::from_le_bytes(a2())),
            Self::I32 => f64::from(i32::from_le_bytes(a4())),
            Self::U32 => f64::from(u32::from_le_bytes(a4())),
            Self::F32 => f64::from(f32::from_le_bytes(a4())),
            Self::F64 => f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]),
        }
    }
}

/// A property: a scalar, or a list with a count type and an item type.
#[derive(Clone, Debug)]
enum Kind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Clone, Debug)]
struct Property {
    name: String,
    kind: Kind,
}

#[derive(Clone, Debug)]
struct Element {
    name: String,
    count: usize,
    properties: Vec<Property>,
}

impl Element {
    /// The fewest bytes one item can take (lists may be empty).
    fn min_item_bytes(&self) -> usize {
        self.properties
            .iter()
            .map(|p| match p.kind {
                Kind::Scalar(s) => s.size(),
                Kind::List { count, .. } => count.size(),
            })
            .sum()
    }

    fn property(&self, name: &str) -> Option<usize> {
        self.properties.iter().position(|p| p.name == name)
    }
}

/// A bounds-checked reader over the body.
struct Cursor<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl Cursor<'_> {
    fn take(&mut self, n: usize) -> Option<&[u8]> {
        let end = self.at.checked_add(n)?;
        let slice = self.bytes.get(self.at..end)?;
        self.at = end;
        Some(slice)
    }

    fn scalar(&mut self, s: Scalar) -> Option<f64> {
        self.take(s.size()).map(|b| s.decode(b))
    }

    fn remaining(&self) -> usize {
        self.bytes.len() - self.at
    }
}

/// Parses the header; returns the elements and the offset of the body.
fn parse_header(bytes: &[u8], path: &Path) -> Result<(Vec<Element>, usize), AirwayError> {
    let err = |detail: String| AirwayError::Ply {
        detail,
        path: path.to_path_buf(),
    };
    let limit = bytes.len().min(MAX_HEADER_BYTES);
    let marker = b"end_header";
    let mut end = None;
    let mut line_start = 0;
    for (i, &b) in bytes[..limit].iter().enumerate() {
        if b == b'\n' {
            let line = &bytes[line_start..i];
            let line = line.strip_suffix(b"\r").unwrap_or(line);
            if line == marker {
                end = Some(i + 1);
                break;
            }
            line_start = i + 1;
        }
    }
    let Some(body_start) = end else {
        return Err(err(format!(
            "no `end_header` line in the first {limit} bytes; not a PLY file or truncated header"
        )));
    };
    let text = std::str::from_utf8(&bytes[..body_start])
        .map_err(|_| err("the header is not ASCII text".to_owned()))?;
    let mut lines = text.lines().map(|l| l.trim_end_matches('\r'));
    if lines.next() != Some("ply") {
        return Err(err("the first line is not `ply`".to_owned()));
    }
    let mut elements: Vec<Element> = Vec::new();
    let mut format_seen = false;
    for (n, line) in lines.enumerate() {
        let line_no = n + 2;
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["format", "binary_little_endian", "1.0"] => format_seen = true,
            ["format", other @ ..] => {
                return Err(err(format!(
                    "header line {line_no}: format `{}` is not read; only `binary_little_endian 1.0`",
                    other.join(" ")
                )));
            }
            ["comment", ..] | ["obj_info", ..] | [] => {}
            ["element", name, count] => {
                let count: usize = count.parse().map_err(|_| {
                    err(format!(
                        "header line {line_no}: element `{name}` count `{count}` is not a number"
                    ))
                })?;
                elements.push(Element {
                    name: (*name).to_owned(),
                    count,
                    properties: Vec::new(),
                });
            }
            ["property", "list", count, item, name] => {
                let (Some(count), Some(item)) = (Scalar::parse(count), Scalar::parse(item)) else {
                    return Err(err(format!(
                        "header line {line_no}: list property `{name}` has an unknown type"
                    )));
                };
                if matches!(count, Scalar::F32 | Scalar::F64) {
                    return Err(err(format!(
                        "header line {line_no}: list property `{name}` has a floating-point count"
                    )));
                }
                let Some(element) = elements.last_mut() else {
                    return Err(err(format!(
                        "header line {line_no}: property before any element"
                    )));
                };
                element.properties.push(Property {
                    name: (*name).to_owned(),
                    kind: Kind::List { count, item },
                });
            }
            ["property", ty, name] => {
                let Some(scalar) = Scalar::parse(ty) else {
                    return Err(err(format!(
                        "header line {line_no}: property `{name}` has unknown type `{ty}`"
                    )));
                };
                let Some(element) = elements.last_mut() else {
                    return Err(err(format!(
                        "header line {line_no}: property before any element"
                    )));
                };
                element.properties.push(Property {
                    name: (*name).to_owned(),
                    kind: Kind::Scalar(scalar),
                });
            }
            ["end_header"] => break,
            _ => {
                return Err(err(format!("header line {line_no}: cannot parse `{line}`")));
            }
        }
    }
    if !format_seen {
        return Err(err("no `format binary_little_endian 1.0` line".to_owned()));
    }
    Ok((elements, body_start))
}

/// Converts a decoded value to a vertex index or branch id.
fn to_u32(v: f64) -> Option<u32> {
    (v >= 0.0 && v <= f64::from(u32::MAX) && v.fract() == 0.0).then_some(v as u32)
}

/// Reads `airway.ply` bytes (`path` is only for messages) into a mesh. Values come back bit for
/// bit as written; the caller checks the mesh against the tree.
pub fn decode(bytes: &[u8], path: &Path) -> Result<TriMesh, AirwayError> {
    let err = |detail: String| AirwayError::Ply {
        detail,
        path: path.to_path_buf(),
    };
    let (elements, body_start) = parse_header(bytes, path)?;
    let vertex_names = [
        "x",
        "y",
        "z",
        "nx",
        "ny",
        "nz",
        "branch",
        "along_mm",
        "around_rad",
    ];
    let Some(vertex_element) = elements.iter().position(|e| e.name == "vertex") else {
        return Err(err("no `element vertex` in the header".to_owned()));
    };
    let Some(face_element) = elements.iter().position(|e| e.name == "face") else {
        return Err(err("no `element face` in the header".to_owned()));
    };
    let mut vertex_slots = [0_usize; 9];
    for (slot, name) in vertex_slots.iter_mut().zip(vertex_names) {
        let element = &elements[vertex_element];
        let Some(i) = element.property(name) else {
            return Err(err(format!("element vertex has no property `{name}`")));
        };
        if !matches!(element.properties[i].kind, Kind::Scalar(_)) {
            return Err(err(format!(
                "vertex property `{name}` is a list; a number is needed"
            )));
        }
        *slot = i;
    }
    let faces = &elements[face_element];
    let Some(index_property) = faces
        .property("vertex_indices")
        .or_else(|| faces.property("vertex_index"))
    else {
        return Err(err(
            "element face has no list property `vertex_indices`".to_owned()
        ));
    };
    if !matches!(faces.properties[index_property].kind, Kind::List { .. }) {
        return Err(err(
            "face property `vertex_indices` is not a list".to_owned()
        ));
    }

    let mut cursor = Cursor {
        bytes,
        at: body_start,
    };
    let mut mesh = TriMesh::default();
    let mut values: Vec<f64> = Vec::new();
    let mut list: Vec<f64> = Vec::new();
    for (e, element) in elements.iter().enumerate() {
        let needed = element.count.checked_mul(element.min_item_bytes());
        if needed.is_none_or(|n| n > cursor.remaining()) {
            return Err(err(format!(
                "the header declares {} `{}` items, more than the {} bytes left can hold; \
                 the file is truncated or the header is wrong",
                element.count,
                element.name,
                cursor.remaining()
            )));
        }
        if e == vertex_element {
            mesh.positions_mm.reserve(element.count);
            mesh.normals.reserve(element.count);
            mesh.branch_ids.reserve(element.count);
            mesh.surface_coords.reserve(element.count);
        } else if e == face_element {
            mesh.triangles.reserve(element.count);
        }
        for item in 0..element.count {
            let ends_early = |name: &str| {
                err(format!(
                    "the file ends early, in {} {item} property `{name}`",
                    element.name
                ))
            };
            values.clear();
            for (k, property) in element.properties.iter().enumerate() {
                match property.kind {
                    Kind::Scalar(s) => {
                        let v = cursor.scalar(s).ok_or_else(|| ends_early(&property.name))?;
                        values.push(v);
                    }
                    Kind::List { count, item: ty } => {
                        let n = cursor
                            .scalar(count)
                            .ok_or_else(|| ends_early(&property.name))?;
                        // Counts are integer types, so `n` is integral; negative counts are
                        // corrupt.
                        if n < 0.0 {
                            return Err(err(format!(
                                "{} {item} property `{}` has a negative count {n}",
                                element.name, property.name
                            )));
                        }
                        let keep = e == face_element && k == index_property;
                        if keep {
                            list.clear();
                        }
                        for _ in 0..n as usize {
                            let v = cursor
                                .scalar(ty)
                                .ok_or_else(|| ends_early(&property.name))?;
                            if keep {
                                list.push(v);
                            }
                        }
                        values.push(n);
                    }
                }
            }
            if e == vertex_element {
                let v = |slot: usize| values[vertex_slots[slot]] as f32;
                mesh.positions_mm.push(Vec3::new(v(0), v(1), v(2)));
                mesh.normals.push(Vec3::new(v(3), v(4), v(5)));
                let branch = values[vertex_slots[6]];
                let Some(branch) = to_u32(branch) else {
                    return Err(AirwayError::InvalidField {
                        field: format!("vertex[{item}].branch"),
                        reason: format!("is {branch}; a branch id is a whole number 0..2^32"),
                        path: path.to_path_buf(),
                    });
                };
                mesh.branch_ids.push(branch);
                mesh.surface_coords.push([v(7), v(8)]);
            } else if e == face_element {
                let tri: Option<Vec<u32>> = list.iter().map(|&v| to_u32(v)).collect();
                match tri.as_deref() {
                    Some(&[a, b, c]) => mesh.triangles.push([a, b, c]),
                    Some(other) if other.len() != 3 => {
                        return Err(AirwayError::InvalidField {
                            field: format!("face[{item}].vertex_indices"),
                            reason: format!(
                                "has {} vertices; only triangles are read",
                                other.len()
                            ),
                            path: path.to_path_buf(),
                        });
                    }
                    _ => {
                        return Err(AirwayError::InvalidField {
                            field: format!("face[{item}].vertex_indices"),
                            reason: "holds an index that is not a whole number 0..2^32".to_owned(),
                            path: path.to_path_buf(),
                        });
                    }
                }
            }
        }
    }
    if cursor.remaining() != 0 {
        return Err(err(format!(
            "{} bytes follow the last element; the header and the body disagree",
            cursor.remaining()
        )));
    }
    Ok(mesh)
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use super::*;
    use crate::airway::fixtures::{small_tree, tube_mesh};

    fn path() -> PathBuf {
        PathBuf::from("/data/p7/airway.ply")
    }

    fn detail(result: Result<TriMesh, AirwayError>) -> String {
        match result {
            Err(AirwayError::Ply { detail, path: p }) => {
                assert_eq!(p, path());
                detail
            }
            Err(AirwayError::InvalidField { field, reason, .. }) => format!("{field}: {reason}"),
            Ok(_) => panic!("expected an error"),
            Err(other) => panic!("unexpected error {other}"),
        }
    }

    #[test]
    fn header_and_body_sizes_are_as_declared() {
        let mesh = tube_mesh(&small_tree());
        let bytes = encode(&mesh);
        let head = header(mesh.vertex_count(), mesh.triangle_count());
        assert!(bytes.starts_with(head.as_bytes()));
        assert_eq!(
            bytes.len(),
            head.len() + 36 * mesh.vertex_count() + 13 * mesh.triangle_count()
        );
        assert!(head.contains("format binary_little_endian 1.0\n"));
        assert!(head.contains("comment frame LPS"));
        assert!(head.contains("comment units millimetres"));
        assert!(head.contains(&format!("element vertex {}\n", mesh.vertex_count())));
        assert!(head.contains("property uint branch\n"));
        assert!(head.contains("property list uchar uint vertex_indices\nend_header\n"));
        assert_eq!(decode(&bytes, &path()).expect("decode"), mesh);
    }

    /// A PLY written by another tool: properties reordered, doubles and ints, an extra vertex
    /// property, an extra element, CRLF line ends, a `vertex_index` face list with int counts.
    #[test]
    fn reads_other_layouts_and_types() {
        let mut b = b"ply\r\nformat binary_little_endian 1.0\r\ncomment from elsewhere\r\n\
            element vertex 3\r\nproperty double z\r\nproperty float x\r\nproperty float y\r\n\
            property uchar red\r\nproperty float nz\r\nproperty float ny\r\nproperty float nx\r\n\
            property int branch\r\nproperty float around_rad\r\nproperty double along_mm\r\n\
            element face 1\r\nproperty list int uint vertex_index\r\n\
            element edge 1\r\nproperty int vertex1\r\nproperty int vertex2\r\nend_header\r\n"
            .to_vec();
        for i in 0..3_u8 {
            let f = f32::from(i);
            b.extend_from_slice(&(f64::from(f) + 0.5).to_le_bytes()); // z
            b.extend_from_slice(&f.to_le_bytes()); // x
            b.extend_from_slice(&(-f).to_le_bytes()); // y
            b.push(200); // red
            b.extend_from_slice(&1.0_f32.to_le_bytes()); // nz
            b.extend_from_slice(&0.0_f32.to_le_bytes()); // ny
            b.extend_from_slice(&0.0_f32.to_le_bytes()); // nx
            b.extend_from_slice(&i32::from(i).to_le_bytes()); // branch
            b.extend_from_slice(&0.25_f32.to_le_bytes()); // around
            b.extend_from_slice(&(f64::from(f) * 2.0).to_le_bytes()); // along
        }
        b.extend_from_slice(&3_i32.to_le_bytes());
        for v in [0_u32, 1, 2] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b.extend_from_slice(&0_i32.to_le_bytes());
        b.extend_from_slice(&1_i32.to_le_bytes());
        let mesh = decode(&b, &path()).expect("decode");
        assert_eq!(mesh.positions_mm[2], Vec3::new(2.0, -2.0, 2.5));
        assert_eq!(mesh.normals[1], Vec3::Z);
        assert_eq!(mesh.branch_ids, [0, 1, 2]);
        assert_eq!(mesh.surface_coords[2], [4.0, 0.25]);
        assert_eq!(mesh.triangles, [[0, 1, 2]]);
    }

    #[test]
    fn bad_headers_and_bodies_are_named() {
        let mesh = tube_mesh(&small_tree());
        let good = encode(&mesh);
        let text_header = |from: &str, to: &str| {
            let mut s = String::from_utf8_lossy(&good[..good.len() - 1]).into_owned();
            assert!(s.contains(from), "{from}");
            s = s.replacen(from, to, 1);
            s.into_bytes()
        };
        let cases: Vec<(Vec<u8>, &str)> = vec![
            (b"solid ascii stl".to_vec(), "end_header"),
            (
                b"plx\nformat binary_little_endian 1.0\nend_header\n".to_vec(),
                "first line",
            ),
            (
                text_header("binary_little_endian", "ascii"),
                "format `ascii 1.0`",
            ),
            (
                text_header("binary_little_endian", "binary_big_endian"),
                "format",
            ),
            (
                text_header("property float nz", "property float nq"),
                "`nz`",
            ),
            (
                text_header("property uint branch", "property quad branch"),
                "unknown type `quad`",
            ),
            (
                text_header("element face", "element facet"),
                "no `element face`",
            ),
            (
                text_header("element vertex ", "element vertex 9"),
                "truncated or the header",
            ),
            (
                text_header("element vertex ", "element vertex x"),
                "is not a number",
            ),
            (good[..good.len() - 5].to_vec(), "ends early, in face"),
            (
                [good.as_slice(), &[0, 0]].concat(),
                "bytes follow the last element",
            ),
        ];
        for (bytes, expected) in cases {
            let d = detail(decode(&bytes, &path()));
            assert!(d.contains(expected), "expected `{expected}` in `{d}`");
        }
        // A quad face.
        let mut quad = good.clone();
        let first_face = good.len() - 13 * mesh.triangle_count();
        quad[first_face] = 4;
        let d = detail(decode(&quad, &path()));
        assert!(
            d.contains("face[0].vertex_indices") && d.contains("4 vertices"),
            "{d}"
        );
    }
}
