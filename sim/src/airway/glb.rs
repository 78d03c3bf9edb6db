//! `airway.glb`: the airway for glTF viewers (Blender, three.js, any glTF 2.0 viewer), as a
//! binary glTF 2.0 file that passes the Khronos validator.
//!
//! - Vertex positions are LPS world **metres** (glTF's unit). glTF is Y-up, so the root node
//!   `airway` carries the LPS→glTF rotation as its matrix: (x, y, z)_LPS → (x, z, −y), i.e.
//!   glTF X = patient left, Y = superior, Z = anterior. Applying the node matrix gives a
//!   correctly oriented, upright patient; ignoring it gives raw LPS metres.
//! - Node `lumen`: the lumen mesh, one triangle primitive with POSITION (with min/max), NORMAL,
//!   `_BRANCH` (the branch id as a float scalar: the glTF spec forbids unsigned-int custom
//!   attributes, and floats hold ids exactly below 2^24) and u32 indices, with a pale pink,
//!   double-sided material (viewers look from inside the lumen, at back faces).
//! - Node `centerlines`: one child node per branch, named by the branch (its anatomical name or
//!   `branch <id>`), holding a mesh with one LINES primitive along the branch centerline.
//! - `extras`: the root node holds the tree (schema, seed, and per branch: id, name, parent,
//!   children, generation, Horsfield order, lobe); each centerline node holds its branch's.
//!
//! The binary chunk holds six buffer views, each 4-byte aligned: mesh positions, normals and
//! branch ids (vertex attributes, with byteStride), mesh indices (element array), all centerline
//! positions and all centerline indices (one accessor per branch at an offset).

use gltf_json as json;
use json::validation::{Checked, USize64};
use serde::Serialize;

use super::{Airway, AirwayError, json::SCHEMA};
use crate::anatomy::{Branch, BranchId, Lobe};

/// The file's name inside an airway folder.
pub const FILE_NAME: &str = "airway.glb";

/// Node matrix (column-major) mapping LPS (x left, y posterior, z superior) to glTF's Y-up frame
/// (X left, Y up, Z anterior): (x, y, z) → (x, z, −y). A proper rotation (determinant +1), so
/// triangle winding is kept.
pub const GLTF_FROM_LPS: [f32; 16] = [
    1.0, 0.0, 0.0, 0.0, // column 0: LPS x → glTF X
    0.0, 0.0, -1.0, 0.0, // column 1: LPS y (posterior) → glTF −Z
    0.0, 1.0, 0.0, 0.0, // column 2: LPS z (superior) → glTF Y
    0.0, 0.0, 0.0, 1.0,
];

/// Lumen colour, linear RGBA: pale pink mucosa.
const LUMEN_RGBA: [f32; 4] = [0.9, 0.55, 0.52, 1.0];
/// Centerline colour, linear RGBA: a blue that stands out against the mucosa.
const CENTERLINE_RGBA: [f32; 4] = [0.1, 0.35, 0.9, 1.0];

/// Branch ids are written as f32, exact up to 2^24.
const MAX_FLOAT_EXACT_ID: usize = 1 << 24;

const GLB_MAGIC: u32 = 0x4654_6C67; // "glTF"
const GLB_VERSION: u32 = 2;
const CHUNK_JSON: u32 = 0x4E4F_534A; // "JSON"
const CHUNK_BIN: u32 = 0x004E_4942; // "BIN\0"

/// A branch as written into `extras`.
#[derive(Serialize)]
struct BranchExtras<'a> {
    id: BranchId,
    name: Option<&'a str>,
    parent: Option<BranchId>,
    children: &'a [BranchId],
    generation: u32,
    horsfield_order: u32,
    lobe: Option<&'static str>,
}

impl<'a> BranchExtras<'a> {
    fn of(b: &'a Branch) -> Self {
        Self {
            id: b.id,
            name: b.name.as_deref(),
            parent: b.parent,
            children: &b.children,
            generation: b.generation,
            horsfield_order: b.horsfield_order,
            lobe: b.lobe.map(Lobe::as_str),
        }
    }
}

/// The tree as written into the root node's `extras`.
#[derive(Serialize)]
struct TreeExtras<'a> {
    schema: &'static str,
    frame: &'static str,
    seed: u64,
    branches: Vec<BranchExtras<'a>>,
}

/// `extras` from a value that always serialises (plain structs of numbers and strings).
fn extras<T: Serialize>(value: &T) -> json::Extras {
    Some(
        serde_json::value::to_raw_value(value)
            .expect("plain structs of numbers and strings always serialise to JSON"),
    )
}

/// The binary chunk under construction.
#[derive(Default)]
struct Bin {
    bytes: Vec<u8>,
}

impl Bin {
    fn push_f32(&mut self, v: f32) {
        self.bytes.extend_from_slice(&v.to_le_bytes());
    }

    fn push_u32(&mut self, v: u32) {
        self.bytes.extend_from_slice(&v.to_le_bytes());
    }

    /// Adds a buffer view over the bytes written since `start`.
    fn view(
        &self,
        root: &mut json::Root,
        start: usize,
        name: &str,
        stride: Option<usize>,
        target: json::buffer::Target,
    ) -> json::Index<json::buffer::View> {
        root.push(json::buffer::View {
            buffer: json::Index::new(0),
            byte_length: USize64::from(self.bytes.len() - start),
            byte_offset: Some(USize64::from(start)),
            byte_stride: stride.map(json::buffer::Stride),
            name: Some(name.to_owned()),
            target: Some(Checked::Valid(target)),
            extensions: None,
            extras: None,
        })
    }
}

/// An accessor description.
struct AccessorSpec<'a> {
    view: json::Index<json::buffer::View>,
    byte_offset: usize,
    count: usize,
    component: json::accessor::ComponentType,
    kind: json::accessor::Type,
    bounds: Option<([f32; 3], [f32; 3])>,
    name: &'a str,
}

fn accessor(root: &mut json::Root, spec: AccessorSpec<'_>) -> json::Index<json::Accessor> {
    let to_value = |v: [f32; 3]| serde_json::Value::from(v.map(f64::from).to_vec());
    root.push(json::Accessor {
        buffer_view: Some(spec.view),
        byte_offset: Some(USize64::from(spec.byte_offset)),
        count: USize64::from(spec.count),
        component_type: Checked::Valid(json::accessor::GenericComponentType(spec.component)),
        extensions: None,
        extras: None,
        type_: Checked::Valid(spec.kind),
        min: spec.bounds.map(|(lo, _)| to_value(lo)),
        max: spec.bounds.map(|(_, hi)| to_value(hi)),
        name: Some(spec.name.to_owned()),
        normalized: false,
        sparse: None,
    })
}

/// LPS millimetres to LPS metres, per component. Division rather than multiplication by 0.001
/// (which is not exact in binary) gives the correctly rounded metre value.
fn metres(p_mm: glam::Vec3) -> [f32; 3] {
    [p_mm.x / 1000.0, p_mm.y / 1000.0, p_mm.z / 1000.0]
}

/// Component-wise bounds of points already converted to metres.
fn bounds(points: impl Iterator<Item = [f32; 3]>) -> ([f32; 3], [f32; 3]) {
    points.fold(
        ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]),
        |(mut lo, mut hi), p| {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
            (lo, hi)
        },
    )
}

fn material(
    root: &mut json::Root,
    name: &str,
    rgba: [f32; 4],
    double_sided: bool,
) -> json::Index<json::Material> {
    root.push(json::Material {
        name: Some(name.to_owned()),
        double_sided,
        pbr_metallic_roughness: json::material::PbrMetallicRoughness {
            base_color_factor: json::material::PbrBaseColorFactor(rgba),
            metallic_factor: json::material::StrengthFactor(0.0),
            roughness_factor: json::material::StrengthFactor(0.6),
            ..Default::default()
        },
        ..Default::default()
    })
}

fn primitive(
    attributes: Vec<(json::mesh::Semantic, json::Index<json::Accessor>)>,
    indices: json::Index<json::Accessor>,
    material: json::Index<json::Material>,
    mode: json::mesh::Mode,
) -> json::mesh::Primitive {
    json::mesh::Primitive {
        attributes: attributes
            .into_iter()
            .map(|(semantic, index)| (Checked::Valid(semantic), index))
            .collect(),
        extensions: None,
        extras: None,
        indices: Some(indices),
        material: Some(material),
        mode: Checked::Valid(mode),
        targets: None,
    }
}

fn node(name: String) -> json::Node {
    json::Node {
        name: Some(name),
        ..Default::default()
    }
}

/// The bytes of `airway.glb` for an airway. Deterministic. Fails only when branch ids are too
/// many to be stored exactly as floats (above 2^24 branches) or the file would pass 4 GiB.
pub fn encode(airway: &Airway) -> Result<Vec<u8>, AirwayError> {
    let tree = airway.tree();
    let mesh = airway.mesh();
    if tree.branches.len() > MAX_FLOAT_EXACT_ID {
        return Err(AirwayError::Invalid {
            field: "tree.branches".to_owned(),
            reason: format!(
                "{} branches; glTF `_BRANCH` ids are floats, exact only below 2^24",
                tree.branches.len()
            ),
        });
    }
    let mut root = json::Root {
        asset: json::Asset {
            generator: Some(format!("bronchosim {}", env!("CARGO_PKG_VERSION"))),
            ..Default::default()
        },
        ..Default::default()
    };
    let mut bin = Bin::default();
    let mut root_node = node("airway".to_owned());
    root_node.matrix = Some(GLTF_FROM_LPS);
    root_node.extras = extras(&TreeExtras {
        schema: SCHEMA,
        frame: "mesh positions in LPS metres (x left, y posterior, z superior; origin main \
                carina); this node maps LPS to glTF Y-up: (x, y, z) -> (x, z, -y)",
        seed: tree.seed,
        branches: tree.branches.iter().map(BranchExtras::of).collect(),
    });
    let mut root_children = Vec::new();

    let line_material = material(&mut root, "centerline", CENTERLINE_RGBA, false);

    // The lumen mesh; glTF accessors must not be empty, so an empty mesh is left out.
    if mesh.vertex_count() > 0 && mesh.triangle_count() > 0 {
        let lumen_material = material(&mut root, "airway mucosa", LUMEN_RGBA, true);
        let v = mesh.vertex_count();
        let positions_m: Vec<[f32; 3]> = mesh.positions_mm.iter().map(|&p| metres(p)).collect();
        let start = bin.bytes.len();
        positions_m.iter().flatten().for_each(|&c| bin.push_f32(c));
        let view = bin.view(
            &mut root,
            start,
            "lumen positions",
            Some(12),
            json::buffer::Target::ArrayBuffer,
        );
        let position = accessor(
            &mut root,
            AccessorSpec {
                view,
                byte_offset: 0,
                count: v,
                component: json::accessor::ComponentType::F32,
                kind: json::accessor::Type::Vec3,
                bounds: Some(bounds(positions_m.iter().copied())),
                name: "lumen POSITION (LPS m)",
            },
        );
        let start = bin.bytes.len();
        for n in &mesh.normals {
            // Renormalised in f64 so the unit-length check holds even for normals at the edge
            // of the mesh's own tolerance.
            let len = n.as_dvec3().length();
            for c in [n.x, n.y, n.z] {
                bin.push_f32((f64::from(c) / len) as f32);
            }
        }
        let view = bin.view(
            &mut root,
            start,
            "lumen normals",
            Some(12),
            json::buffer::Target::ArrayBuffer,
        );
        let normal = accessor(
            &mut root,
            AccessorSpec {
                view,
                byte_offset: 0,
                count: v,
                component: json::accessor::ComponentType::F32,
                kind: json::accessor::Type::Vec3,
                bounds: None,
                name: "lumen NORMAL",
            },
        );
        let start = bin.bytes.len();
        // Exact: ids were checked to be below 2^24.
        mesh.branch_ids.iter().for_each(|&b| bin.push_f32(b as f32));
        let view = bin.view(
            &mut root,
            start,
            "lumen branch ids",
            Some(4),
            json::buffer::Target::ArrayBuffer,
        );
        let branch = accessor(
            &mut root,
            AccessorSpec {
                view,
                byte_offset: 0,
                count: v,
                component: json::accessor::ComponentType::F32,
                kind: json::accessor::Type::Scalar,
                bounds: None,
                name: "lumen _BRANCH (branch id)",
            },
        );
        let start = bin.bytes.len();
        mesh.triangles
            .iter()
            .flatten()
            .for_each(|&i| bin.push_u32(i));
        let view = bin.view(
            &mut root,
            start,
            "lumen indices",
            None,
            json::buffer::Target::ElementArrayBuffer,
        );
        let indices = accessor(
            &mut root,
            AccessorSpec {
                view,
                byte_offset: 0,
                count: mesh.triangle_count() * 3,
                component: json::accessor::ComponentType::U32,
                kind: json::accessor::Type::Scalar,
                bounds: None,
                name: "lumen indices",
            },
        );
        let lumen_mesh = root.push(json::Mesh {
            extensions: None,
            extras: None,
            name: Some("airway lumen".to_owned()),
            primitives: vec![primitive(
                vec![
                    (json::mesh::Semantic::Positions, position),
                    (json::mesh::Semantic::Normals, normal),
                    (json::mesh::Semantic::Extras("BRANCH".to_owned()), branch),
                ],
                indices,
                lumen_material,
                json::mesh::Mode::Triangles,
            )],
            weights: None,
        });
        let mut lumen = node("lumen".to_owned());
        lumen.mesh = Some(lumen_mesh);
        root_children.push(root.push(lumen));
    }

    // Centerlines: every branch's points in one view, its segment indices in another, and one
    // accessor pair per branch at its offset (validated trees have at least two points each).
    let points_start = bin.bytes.len();
    let mut point_offsets = Vec::with_capacity(tree.branches.len());
    for b in &tree.branches {
        point_offsets.push(bin.bytes.len() - points_start);
        b.points_mm
            .iter()
            .flat_map(|&p| metres(p))
            .for_each(|c| bin.push_f32(c));
    }
    let points_view = bin.view(
        &mut root,
        points_start,
        "centerline positions",
        Some(12),
        json::buffer::Target::ArrayBuffer,
    );
    let index_start = bin.bytes.len();
    let mut index_offsets = Vec::with_capacity(tree.branches.len());
    for b in &tree.branches {
        index_offsets.push(bin.bytes.len() - index_start);
        for k in 1..b.points_mm.len() as u32 {
            bin.push_u32(k - 1);
            bin.push_u32(k);
        }
    }
    let index_view = bin.view(
        &mut root,
        index_start,
        "centerline indices",
        None,
        json::buffer::Target::ElementArrayBuffer,
    );
    let mut centerline_nodes = Vec::with_capacity(tree.branches.len());
    for (i, b) in tree.branches.iter().enumerate() {
        let label = b.name.clone().unwrap_or_else(|| format!("branch {}", b.id));
        let position = accessor(
            &mut root,
            AccessorSpec {
                view: points_view,
                byte_offset: point_offsets[i],
                count: b.points_mm.len(),
                component: json::accessor::ComponentType::F32,
                kind: json::accessor::Type::Vec3,
                bounds: Some(bounds(b.points_mm.iter().map(|&p| metres(p)))),
                name: &format!("centerline {label} POSITION (LPS m)"),
            },
        );
        let indices = accessor(
            &mut root,
            AccessorSpec {
                view: index_view,
                byte_offset: index_offsets[i],
                count: 2 * (b.points_mm.len() - 1),
                component: json::accessor::ComponentType::U32,
                kind: json::accessor::Type::Scalar,
                bounds: None,
                name: &format!("centerline {label} indices"),
            },
        );
        let line_mesh = root.push(json::Mesh {
            extensions: None,
            extras: None,
            name: Some(format!("centerline {label}")),
            primitives: vec![primitive(
                vec![(json::mesh::Semantic::Positions, position)],
                indices,
                line_material,
                json::mesh::Mode::Lines,
            )],
            weights: None,
        });
        let mut line = node(label);
        line.mesh = Some(line_mesh);
        line.extras = extras(&BranchExtras::of(b));
        centerline_nodes.push(root.push(line));
    }
    let mut centerlines = node("centerlines".to_owned());
    centerlines.children = Some(centerline_nodes);
    root_children.push(root.push(centerlines));

    root_node.children = Some(root_children);
    let root_index = root.push(root_node);
    let scene = root.push(json::Scene {
        extensions: None,
        extras: None,
        name: Some("airway".to_owned()),
        nodes: vec![root_index],
    });
    root.scene = Some(scene);
    root.push(json::Buffer {
        byte_length: USize64::from(bin.bytes.len()),
        name: Some("airway data".to_owned()),
        uri: None,
        extensions: None,
        extras: None,
    });

    let json_bytes = root
        .to_vec()
        .expect("a glTF document of plain numbers and strings always serialises");
    container(json_bytes, bin.bytes)
}

/// The GLB container: a 12-byte header, the JSON chunk padded with spaces and the binary chunk
/// padded with zeros, each to a multiple of 4 bytes.
/// GLB lengths are u32, so the whole file must stay below 4 GiB.
fn container(mut json_bytes: Vec<u8>, mut bin: Vec<u8>) -> Result<Vec<u8>, AirwayError> {
    while !json_bytes.len().is_multiple_of(4) {
        json_bytes.push(b' ');
    }
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let total = 12 + 8 + json_bytes.len() + 8 + bin.len();
    if u32::try_from(total).is_err() {
        return Err(AirwayError::Invalid {
            field: "mesh".to_owned(),
            reason: format!("{total} bytes of glTF; a GLB file must stay below 4 GiB"),
        });
    }
    let mut out = Vec::with_capacity(total);
    for word in [
        GLB_MAGIC,
        GLB_VERSION,
        total as u32,
        json_bytes.len() as u32,
        CHUNK_JSON,
    ] {
        out.extend_from_slice(&word.to_le_bytes());
    }
    out.extend_from_slice(&json_bytes);
    for word in [bin.len() as u32, CHUNK_BIN] {
        out.extend_from_slice(&word.to_le_bytes());
    }
    out.extend_from_slice(&bin);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use std::process::Command;

    use ::gltf as reader;
    use glam::Vec3;

    use super::*;
    use crate::airway::fixtures::{small_tree, tube_mesh};

    fn small_airway() -> Airway {
        let tree = small_tree();
        let mesh = tube_mesh(&tree);
        Airway::new(tree, mesh).expect("valid fixture")
    }

    fn u32_at(bytes: &[u8], at: usize) -> u32 {
        u32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]])
    }

    fn extras_json(extras: &json::Extras) -> serde_json::Value {
        let raw = extras.as_ref().expect("extras present");
        serde_json::from_str(raw.get()).expect("extras are JSON")
    }

    #[test]
    fn container_chunks_are_aligned_and_sized() {
        let bytes = encode(&small_airway()).expect("encode");
        assert_eq!(&bytes[..4], b"glTF");
        assert_eq!(u32_at(&bytes, 4), 2);
        assert_eq!(u32_at(&bytes, 8) as usize, bytes.len());
        let json_len = u32_at(&bytes, 12) as usize;
        assert_eq!(&bytes[16..20], b"JSON");
        assert_eq!(json_len % 4, 0);
        let bin_at = 20 + json_len;
        let bin_len = u32_at(&bytes, bin_at) as usize;
        assert_eq!(&bytes[bin_at + 4..bin_at + 8], b"BIN\0");
        assert_eq!(bin_len % 4, 0);
        assert_eq!(bin_at + 8 + bin_len, bytes.len());
    }

    #[test]
    fn reread_with_the_gltf_crate() {
        let airway = small_airway();
        let (tree, mesh) = (airway.tree(), airway.mesh());
        let bytes = encode(&airway).expect("encode");
        let (doc, buffers, _) = reader::import_slice(&bytes).expect("gltf reads it");
        let data = |b: reader::Buffer<'_>| Some(&*buffers[b.index()]);

        let scene = doc.default_scene().expect("default scene");
        let roots: Vec<_> = scene.nodes().collect();
        assert_eq!(roots.len(), 1);
        let root = &roots[0];
        assert_eq!(root.name(), Some("airway"));
        let m = root.transform().matrix();
        // Columns: LPS x → X, LPS y → −Z, LPS z → Y.
        assert_eq!(
            m,
            [
                [1.0, 0.0, 0.0, 0.0],
                [0.0, 0.0, -1.0, 0.0],
                [0.0, 1.0, 0.0, 0.0],
                [0.0, 0.0, 0.0, 1.0]
            ]
        );
        let gltf_from_lps = glam::Mat4::from_cols_array(&GLTF_FROM_LPS);
        assert_eq!(
            gltf_from_lps.transform_vector3(Vec3::new(1.0, 2.0, 3.0)),
            Vec3::new(1.0, 3.0, -2.0)
        );
        assert_eq!(gltf_from_lps.determinant(), 1.0);

        let tree_extras = extras_json(root.extras());
        assert_eq!(tree_extras["schema"], SCHEMA);
        assert_eq!(tree_extras["seed"], 42);
        assert_eq!(
            tree_extras["branches"].as_array().map(Vec::len),
            Some(tree.branches.len())
        );
        assert_eq!(tree_extras["branches"][3]["name"], "LUL");
        assert_eq!(tree_extras["branches"][3]["parent"], 2);
        assert_eq!(tree_extras["branches"][3]["generation"], 2);
        assert_eq!(tree_extras["branches"][3]["lobe"], "LUL");
        assert_eq!(
            tree_extras["branches"][0]["parent"],
            serde_json::Value::Null
        );

        let children: Vec<_> = root.children().collect();
        assert_eq!(
            children.iter().map(|c| c.name()).collect::<Vec<_>>(),
            [Some("lumen"), Some("centerlines")]
        );

        // The lumen.
        let lumen = children[0].mesh().expect("lumen mesh");
        let prim = lumen.primitives().next().expect("one primitive");
        assert_eq!(prim.mode(), reader::mesh::Mode::Triangles);
        let material = prim.material();
        assert!(material.double_sided());
        let r = prim.reader(data);
        let positions: Vec<[f32; 3]> = r.read_positions().expect("positions").collect();
        assert_eq!(positions.len(), mesh.vertex_count());
        for (p_m, p_mm) in positions.iter().zip(&mesh.positions_mm) {
            assert!((Vec3::from_array(*p_m) * 1000.0).distance(*p_mm) < 1e-4);
        }
        let position = prim.get(&reader::Semantic::Positions).expect("POSITION");
        let (lo, hi) = bounds(positions.iter().copied());
        let as_f32 = |v: serde_json::Value| -> Vec<f32> {
            v.as_array()
                .expect("array")
                .iter()
                .map(|x| x.as_f64().expect("number") as f32)
                .collect()
        };
        assert_eq!(as_f32(position.min().expect("min")), lo);
        assert_eq!(as_f32(position.max().expect("max")), hi);
        for n in r.read_normals().expect("normals") {
            assert!((Vec3::from_array(n).length() - 1.0).abs() < 1e-6);
        }
        let indices: Vec<u32> = r.read_indices().expect("indices").into_u32().collect();
        assert_eq!(
            indices,
            mesh.triangles.iter().flatten().copied().collect::<Vec<_>>()
        );
        let branch = prim
            .get(&reader::Semantic::Extras("BRANCH".to_owned()))
            .expect("_BRANCH attribute");
        assert_eq!(branch.count(), mesh.vertex_count());
        assert_eq!(branch.data_type(), reader::accessor::DataType::F32);
        let view = branch.view().expect("view");
        let raw = &buffers[0][view.offset() + branch.offset()..][..4 * branch.count()];
        let ids: Vec<u32> = raw
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as u32)
            .collect();
        assert_eq!(ids, mesh.branch_ids);

        // Centerlines: one named node and LINES primitive per branch.
        let lines: Vec<_> = children[1].children().collect();
        assert_eq!(lines.len(), tree.branches.len());
        for (node, b) in lines.iter().zip(&tree.branches) {
            let expected = b.name.clone().unwrap_or_else(|| format!("branch {}", b.id));
            assert_eq!(node.name(), Some(expected.as_str()));
            assert_eq!(extras_json(node.extras())["id"], b.id);
            let prim = node
                .mesh()
                .expect("mesh")
                .primitives()
                .next()
                .expect("primitive");
            assert_eq!(prim.mode(), reader::mesh::Mode::Lines);
            let r = prim.reader(data);
            let points: Vec<Vec3> = r
                .read_positions()
                .expect("positions")
                .map(|p| Vec3::from_array(p) * 1000.0)
                .collect();
            assert_eq!(points.len(), b.points_mm.len());
            for (p, q) in points.iter().zip(&b.points_mm) {
                assert!(p.distance(*q) < 1e-4);
            }
            let idx: Vec<u32> = r.read_indices().expect("indices").into_u32().collect();
            assert_eq!(idx.len(), 2 * (b.points_mm.len() - 1));
            assert!(
                idx.chunks(2)
                    .enumerate()
                    .all(|(k, pair)| pair == [k as u32, k as u32 + 1])
            );
        }

        // Buffer views: aligned, strides on vertex data only, targets set.
        for view in doc.views() {
            assert_eq!(view.offset() % 4, 0, "{:?}", view.name());
            match view.target() {
                Some(reader::buffer::Target::ArrayBuffer) => {
                    let stride = view.stride().expect("vertex views have byteStride");
                    assert!(stride >= 4 && stride % 4 == 0);
                }
                Some(reader::buffer::Target::ElementArrayBuffer) => assert_eq!(view.stride(), None),
                None => panic!("view {:?} has no target", view.name()),
            }
        }
        for accessor in doc.accessors() {
            assert_eq!(accessor.offset() % 4, 0);
            let view = accessor.view().expect("view");
            let stride = view.stride().unwrap_or(accessor.size());
            assert!(
                accessor.offset() + stride * (accessor.count() - 1) + accessor.size()
                    <= view.length()
            );
        }
    }

    #[test]
    fn an_empty_mesh_leaves_out_the_lumen() {
        let airway = Airway::new(small_tree(), crate::mesh::TriMesh::default()).expect("valid");
        let bytes = encode(&airway).expect("encode");
        let (doc, _, _) = reader::import_slice(&bytes).expect("gltf reads it");
        let root = doc
            .default_scene()
            .and_then(|s| s.nodes().next())
            .expect("root");
        assert_eq!(
            root.children().map(|c| c.name()).collect::<Vec<_>>(),
            [Some("centerlines")]
        );
    }

    /// Runs the Khronos glTF validator (npm `gltf-validator`) through `tools/gltf-validate.mjs`
    /// when node and the package are there (`GLTF_VALIDATOR_DIR` = the folder holding its
    /// `node_modules`). Skips with a reason otherwise, unless `BRONCHOSIM_REQUIRE_VALIDATOR=1`.
    #[test]
    fn khronos_validator_reports_no_errors() {
        let required = std::env::var("BRONCHOSIM_REQUIRE_VALIDATOR").is_ok_and(|v| v == "1");
        let skip = |reason: &str| {
            assert!(!required, "BRONCHOSIM_REQUIRE_VALIDATOR=1 but {reason}");
            eprintln!("skipping the glTF validator test: {reason}");
        };
        let Ok(dir) = std::env::var("GLTF_VALIDATOR_DIR") else {
            return skip("GLTF_VALIDATOR_DIR is not set (npm install gltf-validator there)");
        };
        let package = std::path::Path::new(&dir).join("node_modules/gltf-validator");
        if !package.is_dir() {
            return skip(&format!(
                "no gltf-validator package under {}",
                package.display()
            ));
        }
        if Command::new("node").arg("--version").output().is_err() {
            return skip("`node` is not on PATH");
        }
        let script =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tools/gltf-validate.mjs");
        let out = tempfile::tempdir().expect("temp dir");
        let tubes = small_airway();
        let no_mesh = Airway::new(small_tree(), crate::mesh::TriMesh::default()).expect("valid");
        for (label, airway) in [
            ("tubes", &tubes),
            ("no mesh", &no_mesh),
            ("grown seed 7", crate::airway::fixtures::grown_airway()),
        ] {
            let file = out.path().join("airway.glb");
            std::fs::write(&file, encode(airway).expect("encode")).expect("write");
            let result = Command::new("node")
                .arg(&script)
                .arg(&file)
                .env("GLTF_VALIDATOR_DIR", &dir)
                .output()
                .expect("node runs");
            let report = String::from_utf8_lossy(&result.stdout);
            eprintln!("{label}: {report}");
            assert!(
                result.status.success(),
                "{label}: validator found errors:\n{report}\n{}",
                String::from_utf8_lossy(&result.stderr)
            );
            assert!(
                report.contains(": 0 errors, 0 warnings"),
                "{label}: {report}"
            );
        }
    }
}
