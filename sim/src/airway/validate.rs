//! The invariants every airway tree and mesh must satisfy, checked once, whether they come from
//! growth and meshing or from files, so that queries and writers can rely on them.

use std::path::Path;

use crate::anatomy::AirwayTree;
use crate::mesh::TriMesh;

use super::AirwayError;

/// How far a vertex normal's length may be from 1. Normals are stored as f32 and re-read exactly,
/// so this only has to absorb the meshing's own rounding; glTF validators allow about 5e-4.
const NORMAL_LENGTH_TOLERANCE: f32 = 1e-4;

/// One broken invariant: the field (relative to the tree or mesh) and what is wrong with it.
#[derive(Debug)]
pub(crate) struct Issue {
    pub(crate) field: String,
    pub(crate) reason: String,
}

impl Issue {
    fn new(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            reason: reason.into(),
        }
    }

    /// The error [`super::Airway::new`] reports, with the field prefixed by `tree.` or `mesh.`.
    pub(crate) fn into_error(self, prefix: &str) -> AirwayError {
        AirwayError::Invalid {
            field: format!("{prefix}{}", self.field),
            reason: self.reason,
        }
    }

    /// The error a file reader reports, naming the file.
    pub(crate) fn into_file_error(self, path: &Path) -> AirwayError {
        AirwayError::InvalidField {
            field: self.field,
            reason: self.reason,
            path: path.to_path_buf(),
        }
    }
}

/// Checks the tree's structure and numbers; field names follow `airway.json` (`branches[3].parent`).
pub(crate) fn tree(tree: &AirwayTree) -> Result<(), Issue> {
    if tree.branches.is_empty() {
        return Err(Issue::new("branches", "must hold at least the trachea"));
    }
    if tree.branches.len() > u32::MAX as usize {
        return Err(Issue::new("branches", "more than 2^32 - 1 branches"));
    }
    let n = tree.branches.len();
    for (i, b) in tree.branches.iter().enumerate() {
        let at = |field: &str| format!("branches[{i}].{field}");
        if b.id as usize != i {
            return Err(Issue::new(
                at("id"),
                format!("is {} but must equal its position in the list, {i}", b.id),
            ));
        }
        match b.parent {
            None if i != 0 => {
                return Err(Issue::new(
                    at("parent"),
                    "is null, but only the trachea (branch 0) has no parent",
                ));
            }
            None => {
                if b.generation != 0 {
                    return Err(Issue::new(
                        at("generation"),
                        format!("is {} but the root branch has generation 0", b.generation),
                    ));
                }
            }
            Some(p) => {
                if p as usize >= i {
                    return Err(Issue::new(
                        at("parent"),
                        format!("is {p} but a parent must come before its child (id below {i})"),
                    ));
                }
                let parent = &tree.branches[p as usize];
                if !parent.children.contains(&b.id) {
                    return Err(Issue::new(
                        at("parent"),
                        format!("is {p} but branch {p} does not list {i} among its children"),
                    ));
                }
                if b.generation != parent.generation.saturating_add(1) {
                    return Err(Issue::new(
                        at("generation"),
                        format!(
                            "is {} but must be its parent's generation + 1 = {}",
                            b.generation,
                            u64::from(parent.generation) + 1
                        ),
                    ));
                }
            }
        }
        for (k, &c) in b.children.iter().enumerate() {
            let field = at(&format!("children[{k}]"));
            if c as usize >= n {
                return Err(Issue::new(
                    field,
                    format!("is {c} but there are only {n} branches"),
                ));
            }
            if tree.branches[c as usize].parent != Some(b.id) {
                return Err(Issue::new(
                    field,
                    format!("is {c} but branch {c} does not name {i} as its parent"),
                ));
            }
            if b.children[..k].contains(&c) {
                return Err(Issue::new(field, format!("lists branch {c} twice")));
            }
        }
        if b.points_mm.len() < 2 {
            return Err(Issue::new(
                at("points_mm"),
                format!(
                    "has {} points; a centerline needs at least 2",
                    b.points_mm.len()
                ),
            ));
        }
        if b.radii_mm.len() != b.points_mm.len() {
            return Err(Issue::new(
                at("radii_mm"),
                format!(
                    "has {} radii but points_mm has {} points; they must match",
                    b.radii_mm.len(),
                    b.points_mm.len()
                ),
            ));
        }
        for (k, p) in b.points_mm.iter().enumerate() {
            if !p.is_finite() {
                return Err(Issue::new(
                    at(&format!("points_mm[{k}]")),
                    format!("is {p}; coordinates must be finite"),
                ));
            }
        }
        for (k, &r) in b.radii_mm.iter().enumerate() {
            if !(r.is_finite() && r > 0.0) {
                return Err(Issue::new(
                    at(&format!("radii_mm[{k}]")),
                    format!("is {r}; a radius must be finite and above 0 mm"),
                ));
            }
        }
    }
    // Routes, landmarks and landmark models name branches, so a name must pick one branch.
    let mut seen: std::collections::HashMap<&str, usize> = std::collections::HashMap::new();
    for (i, b) in tree.branches.iter().enumerate() {
        let Some(name) = b.name.as_deref() else {
            continue;
        };
        if let Some(&first) = seen.get(name) {
            return Err(Issue::new(
                format!("branches[{i}].name"),
                format!(
                    "is {name:?}, the name of branch {first} too; branch names must be unique \
                     (routes and landmarks name branches), so rename or unname branch {i}"
                ),
            ));
        }
        seen.insert(name, i);
    }
    // Structure is sound now, so the children's orders can be looked up directly.
    for (i, b) in tree.branches.iter().enumerate() {
        let expected = b
            .children
            .iter()
            .map(|&c| tree.branches[c as usize].horsfield_order)
            .max()
            .map_or(1, |m| m.saturating_add(1));
        if b.horsfield_order != expected {
            return Err(Issue::new(
                format!("branches[{i}].horsfield_order"),
                format!(
                    "is {} but must be {expected} (1 for a terminal branch, else 1 + the largest \
                     order among its children)",
                    b.horsfield_order
                ),
            ));
        }
    }
    Ok(())
}

/// Checks the mesh against itself and against a tree with `branch_count` branches; field names
/// are [`TriMesh`]'s (`normals[17]`, `triangles[3]`); in `airway.ply` index i is vertex or face i.
pub(crate) fn mesh(mesh: &TriMesh, branch_count: usize) -> Result<(), Issue> {
    let n = mesh.positions_mm.len();
    if n > u32::MAX as usize {
        return Err(Issue::new("positions_mm", "more than 2^32 - 1 vertices"));
    }
    for (field, len) in [
        ("normals", mesh.normals.len()),
        ("branch_ids", mesh.branch_ids.len()),
        ("surface_coords", mesh.surface_coords.len()),
    ] {
        if len != n {
            return Err(Issue::new(
                field,
                format!("has {len} entries but there are {n} vertices; they must match"),
            ));
        }
    }
    for (i, p) in mesh.positions_mm.iter().enumerate() {
        if !p.is_finite() {
            return Err(Issue::new(
                format!("positions_mm[{i}]"),
                format!("position {p} is not finite"),
            ));
        }
    }
    for (i, nrm) in mesh.normals.iter().enumerate() {
        let len = nrm.length();
        if !(len.is_finite() && (len - 1.0).abs() <= NORMAL_LENGTH_TOLERANCE) {
            return Err(Issue::new(
                format!("normals[{i}]"),
                format!(
                    "normal {nrm} has length {len}; normals must be unit length (±{NORMAL_LENGTH_TOLERANCE})"
                ),
            ));
        }
    }
    for (i, &b) in mesh.branch_ids.iter().enumerate() {
        if b as usize >= branch_count {
            return Err(Issue::new(
                format!("branch_ids[{i}]"),
                format!("is {b} but the tree has {branch_count} branches"),
            ));
        }
    }
    for (i, [along, around]) in mesh.surface_coords.iter().enumerate() {
        if !along.is_finite() {
            return Err(Issue::new(
                format!("surface_coords[{i}][0]"),
                format!("{along} is not finite"),
            ));
        }
        if !around.is_finite() {
            return Err(Issue::new(
                format!("surface_coords[{i}][1]"),
                format!("{around} is not finite"),
            ));
        }
    }
    for (t, tri) in mesh.triangles.iter().enumerate() {
        if let Some(&bad) = tri.iter().find(|&&v| v as usize >= n) {
            return Err(Issue::new(
                format!("triangles[{t}]"),
                format!("names vertex {bad} but there are {n} vertices"),
            ));
        }
    }
    Ok(())
}
