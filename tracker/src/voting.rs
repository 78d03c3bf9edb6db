//! Branch-level location from landmark detections, voted over a short window (as BronchoTrack).
//!
//! A landmark is visible when any point of its branch's centerline is (DESIGN.md), so a camera
//! in a branch looking distally sees its own branch's remaining centerline and the openings of
//! its descendants: the branch the camera is in is the **lowest common ancestor** (in the tree
//! of named branches) of the detected landmarks — their parent when only the daughters are
//! detected, the branch itself when a single one is. A detector's false alarm would move a plain
//! LCA up the tree, so each frame's location is a score-weighted LCA: the deepest named branch
//! whose subtree holds at least [`SUBTREE_SHARE`] of the frame's total detection score (ties:
//! the larger share, then the lower id). Each frame then votes for its location with that
//! subtree score, and the window's location is the branch with the largest total vote over the
//! last `vote_window` frames (ties: the most recent frame's). Frames without detections vote for
//! nothing but still age the window, so a long occlusion empties it.

use std::collections::{BTreeMap, VecDeque};

use bronchosim::anatomy::BranchId;

use crate::map::TrackerMap;

/// Share of a frame's detection score that a branch's subtree must hold to be that frame's
/// location: high enough that a branch is chosen only when nearly everything seen lies below
/// it, low enough that one weak false alarm does not lift the location up the tree.
pub const SUBTREE_SHARE: f64 = 0.85;

/// One frame's location and its weight.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameVote {
    /// The named branch the frame places the camera in.
    pub branch: BranchId,
    /// The detection score supporting it.
    pub weight: f64,
}

/// The score-weighted lowest common ancestor of one frame's detections (see the module docs).
/// `detections` are `(landmark index, score)` pairs; unknown indices are ignored.
pub fn locate(
    map: &TrackerMap,
    detections: impl IntoIterator<Item = (usize, f64)>,
) -> Option<FrameVote> {
    let mut subtree: BTreeMap<BranchId, f64> = BTreeMap::new();
    let mut total = 0.0;
    for (index, score) in detections {
        let Some(lm) = map.landmarks().landmarks.get(index) else {
            continue;
        };
        if !(score.is_finite() && score > 0.0) {
            continue;
        }
        total += score;
        let mut cur = Some(lm.branch);
        while let Some(id) = cur {
            *subtree.entry(id).or_insert(0.0) += score;
            cur = map.named_parent(id);
        }
    }
    if total <= 0.0 {
        return None;
    }
    subtree
        .iter()
        .filter(|&(_, &s)| s >= SUBTREE_SHARE * total)
        .max_by(|a, b| {
            map.named_depth(*a.0)
                .cmp(&map.named_depth(*b.0))
                .then(a.1.total_cmp(b.1))
                .then(b.0.cmp(a.0))
        })
        .map(|(&branch, &weight)| FrameVote { branch, weight })
}

/// The voting window over recent frames.
#[derive(Clone, Debug, PartialEq)]
pub struct BranchVoter {
    window: usize,
    history: VecDeque<Option<FrameVote>>,
}

impl BranchVoter {
    /// A voter over the last `window` frames (at least 1).
    pub fn new(window: usize) -> Self {
        Self {
            window: window.max(1),
            history: VecDeque::with_capacity(window.max(1)),
        }
    }

    /// Adds one frame's location (`None`: the frame had no usable detections).
    pub fn push(&mut self, vote: Option<FrameVote>) {
        if self.history.len() == self.window {
            self.history.pop_front();
        }
        self.history.push_back(vote);
    }

    /// Forgets every frame.
    pub fn clear(&mut self) {
        self.history.clear();
    }

    /// Frames in the window whose location is `branch`: how consistently the detections name
    /// it (a lone false alarm gives 1).
    pub fn support(&self, branch: BranchId) -> usize {
        self.history
            .iter()
            .filter(|v| v.is_some_and(|v| v.branch == branch))
            .count()
    }

    /// The branch with the largest total vote in the window, if any frame voted.
    pub fn winner(&self) -> Option<BranchId> {
        let mut totals: BTreeMap<BranchId, (f64, usize)> = BTreeMap::new();
        for (age, vote) in self.history.iter().enumerate() {
            if let Some(v) = vote {
                let entry = totals.entry(v.branch).or_insert((0.0, 0));
                entry.0 += v.weight;
                entry.1 = age;
            }
        }
        totals
            .iter()
            .max_by(|a, b| a.1.0.total_cmp(&b.1.0).then(a.1.1.cmp(&b.1.1)))
            .map(|(&id, _)| id)
    }
}
