//! The airway tree as plain data: branches with centerlines, radii and names.

use glam::Vec3;
use serde::{Deserialize, Serialize};

use super::TreeParams;

/// Index of a branch in [`AirwayTree::branches`]; `branches[id].id == id`.
pub type BranchId = u32;

/// The five lobes. Trachea and main bronchi belong to none.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Lobe {
    /// Right upper lobe.
    RUL,
    /// Right middle lobe.
    RML,
    /// Right lower lobe.
    RLL,
    /// Left upper lobe, lingula included.
    LUL,
    /// Left lower lobe.
    LLL,
}

impl Lobe {
    /// Every lobe, in a fixed order (right lung first).
    pub const ALL: [Lobe; 5] = [Lobe::RUL, Lobe::RML, Lobe::RLL, Lobe::LUL, Lobe::LLL];

    /// The lobe's short name as written in files (`"RUL"`, ...).
    pub fn as_str(self) -> &'static str {
        match self {
            Lobe::RUL => "RUL",
            Lobe::RML => "RML",
            Lobe::RLL => "RLL",
            Lobe::LUL => "LUL",
            Lobe::LLL => "LLL",
        }
    }
}

/// One airway segment between two branch points (or a branch point and a terminal cap).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Branch {
    /// Index of this branch in the tree.
    pub id: BranchId,
    /// Anatomical name where it has one (`"Trachea"`, `"RMB"`, `"RB1"`, `"RB1a"`, ...).
    pub name: Option<String>,
    /// The branch this one leaves from; `None` only for the trachea.
    pub parent: Option<BranchId>,
    /// Daughters, in a fixed order.
    pub children: Vec<BranchId>,
    /// Weibel generation: 0 for the trachea, parent's + 1 otherwise.
    pub generation: u32,
    /// Horsfield order: 1 for terminal branches, otherwise 1 + the largest order of the children.
    pub horsfield_order: u32,
    /// The lobe this branch supplies; `None` for the trachea, the main bronchi and the bronchus
    /// intermedius (which supplies two lobes).
    pub lobe: Option<Lobe>,
    /// Centerline polyline from proximal to distal, LPS world millimetres. The first point is
    /// the parent's last point, so parent and child centerlines meet.
    pub points_mm: Vec<Vec3>,
    /// Lumen radius at each centerline point, millimetres.
    pub radii_mm: Vec<f32>,
}

impl Branch {
    /// Arc length of the centerline, millimetres.
    pub fn length_mm(&self) -> f32 {
        self.points_mm.windows(2).map(|w| w[0].distance(w[1])).sum()
    }

    /// Mean of the radii along the centerline, millimetres.
    pub fn mean_radius_mm(&self) -> f32 {
        if self.radii_mm.is_empty() {
            return 0.0;
        }
        self.radii_mm.iter().sum::<f32>() / self.radii_mm.len() as f32
    }

    /// Unit direction from the first to the last centerline point (zero for a degenerate branch).
    pub fn direction(&self) -> Vec3 {
        match (self.points_mm.first(), self.points_mm.last()) {
            (Some(a), Some(b)) => (*b - *a).normalize_or_zero(),
            _ => Vec3::ZERO,
        }
    }

    /// Unit tangent of the centerline at its start (zero for a degenerate branch).
    pub fn start_direction(&self) -> Vec3 {
        match self.points_mm.as_slice() {
            [a, b, ..] => (*b - *a).normalize_or_zero(),
            _ => Vec3::ZERO,
        }
    }

    /// Unit tangent of the centerline at its end (zero for a degenerate branch).
    pub fn end_direction(&self) -> Vec3 {
        match self.points_mm.as_slice() {
            [.., a, b] => (*b - *a).normalize_or_zero(),
            _ => Vec3::ZERO,
        }
    }

    /// True when the branch has no daughters.
    pub fn is_terminal(&self) -> bool {
        self.children.is_empty()
    }
}

/// A whole bronchial tree: branch 0 is the trachea, and branches are stored parents-first.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AirwayTree {
    /// The seed the tree was grown from.
    pub seed: u64,
    /// The parameters it was grown with.
    pub params: TreeParams,
    /// All branches; `branches[i].id == i`, and a parent always precedes its children.
    pub branches: Vec<Branch>,
}

impl AirwayTree {
    /// The branch with this id, if it exists.
    pub fn branch(&self, id: BranchId) -> Option<&Branch> {
        self.branches.get(id as usize)
    }

    /// The first branch with this anatomical name.
    pub fn branch_by_name(&self, name: &str) -> Option<&Branch> {
        self.branches
            .iter()
            .find(|b| b.name.as_deref() == Some(name))
    }

    /// The trachea (branch 0), if the tree is not empty.
    pub fn root(&self) -> Option<&Branch> {
        self.branches.first()
    }

    /// Named branches in id order: the landmarks of the paper (one per named branch).
    pub fn named_branches(&self) -> impl Iterator<Item = &Branch> {
        self.branches.iter().filter(|b| b.name.is_some())
    }

    /// The path of ids from the trachea down to `id`, inclusive.
    pub fn path_from_root(&self, id: BranchId) -> Vec<BranchId> {
        let mut path = Vec::new();
        let mut cur = Some(id);
        while let Some(c) = cur {
            path.push(c);
            cur = self.branch(c).and_then(|b| b.parent);
        }
        path.reverse();
        path
    }

    /// The nearest named ancestor of `id` (itself if named): how a person would say where it is.
    pub fn named_ancestor(&self, id: BranchId) -> Option<&Branch> {
        let mut cur = Some(id);
        while let Some(c) = cur {
            let b = self.branch(c)?;
            if b.name.is_some() {
                return Some(b);
            }
            cur = b.parent;
        }
        None
    }
}
