//! Sparse marching-tetrahedra extraction of the lumen field's zero set.
//!
//! The lattice is global: grid point `(i, j, k)` sits at `(i, j, k) × voxel_mm` in world
//! millimetres and its value is computed with the plan of the hash cell that contains it, so
//! every point has exactly one value whichever brick evaluates it. That is what makes the
//! surfaces of neighbouring bricks meet exactly.
//!
//! Work is done per brick ([`BRICK`]³ cubes, 2³ hash cells). Inside a brick the field is first
//! sampled every second grid point of the cells the surface can reach; a coarse cube (2³ fine
//! cubes) is refined only if its corner signs differ or a corner value is within the field's
//! Lipschitz bound of zero. Refinement is
//! then closed under adjacency: whenever the signs on a face (or edge line) of a refined coarse
//! cube differ, the coarse cube on the other side is refined too, inside the brick or — by a
//! request that runs the neighbour again — in the next brick. At the fixed point every cube
//! around every sign-changing lattice edge has been marched, which is exactly the condition for
//! marching tetrahedra to give a closed surface; the Lipschitz culling only decides how much work
//! is skipped, never whether the mesh closes.
//!
//! Inside a refined coarse cube most fine grid points lie far enough from the surface that a
//! coarse grid point of the same hash cell proves their sign by the same Lipschitz bound; they
//! are not evaluated (about half of all evaluations on the adult tree), and only the corners of
//! crossed edges get exact values. A proved sign is the true sign, so the mesh is the one every
//! point's evaluation would give.
//!
//! Each cube is split into six tetrahedra around its main diagonal (0,0,0)–(1,1,1). The face
//! diagonals this uses run the same way in neighbouring cubes, so all tetrahedra meet face to
//! face and every lattice edge is one of seven directions from its lower end. A surface vertex is
//! keyed by that edge: the brick that contains the edge's lower end owns it, and a triangle in
//! another brick refers to it by (owner offset, local code). Values exactly 0 are nudged to a tiny
//! positive number and interpolation parameters are clamped into `[EDGE_EPS, 1 - EDGE_EPS]`, so
//! no two surface vertices coincide and no triangle collapses to a point.

use std::collections::BTreeMap;

use glam::Vec3;
use rayon::prelude::*;

use super::MeshError;
use super::sdf::{CELL, LumenField, Plan, cell_coords, cell_key};

/// Grid steps per brick edge: a brick is one unit of parallel work and spans `BRICK / CELL`
/// hash cells per axis.
const BRICK: i32 = 8;
/// Hash cells per brick edge.
const CELLS: i32 = BRICK / CELL;
/// Grid points per brick edge (shared faces are evaluated by both bricks, identically).
const N: usize = BRICK as usize + 1;
/// Coarse cubes per brick edge.
const COARSE: i32 = BRICK / 2;

/// Interpolation parameters are kept this far from an edge's ends (fraction of the edge).
const EDGE_EPS: f32 = 0.01;

/// Corner offsets of a cube: bit 0 = x, bit 1 = y, bit 2 = z.
const fn corner(c: u8) -> [i32; 3] {
    [(c & 1) as i32, ((c >> 1) & 1) as i32, ((c >> 2) & 1) as i32]
}

/// The six tetrahedra around the main diagonal, each as a monotone path 0 → … → 7, reordered to
/// positive orientation.
const TETS: [[u8; 4]; 6] = {
    let raw: [[u8; 4]; 6] = [
        [0, 1, 3, 7],
        [0, 1, 5, 7],
        [0, 2, 3, 7],
        [0, 2, 6, 7],
        [0, 4, 5, 7],
        [0, 4, 6, 7],
    ];
    let mut out = raw;
    let mut i = 0;
    while i < 6 {
        let [a, b, c, d] = raw[i];
        let (pa, pb, pc, pd) = (corner(a), corner(b), corner(c), corner(d));
        let u = [pb[0] - pa[0], pb[1] - pa[1], pb[2] - pa[2]];
        let v = [pc[0] - pa[0], pc[1] - pa[1], pc[2] - pa[2]];
        let w = [pd[0] - pa[0], pd[1] - pa[1], pd[2] - pa[2]];
        let det = u[0] * (v[1] * w[2] - v[2] * w[1]) - u[1] * (v[0] * w[2] - v[2] * w[0])
            + u[2] * (v[0] * w[1] - v[1] * w[0]);
        if det < 0 {
            out[i] = [a, b, d, c];
        }
        i += 1;
    }
    out
};

/// Triangles of one tetrahedron case: edges given as pairs of tet-local vertex indices.
#[derive(Clone, Copy)]
struct TetCase {
    /// Number of triangles (0, 1 or 2).
    count: u8,
    /// For two triangles (a quad), the alternative split is in `alt`.
    tris: [[[u8; 2]; 3]; 2],
    alt: [[[u8; 2]; 3]; 2],
}

const fn parity_odd(p: [u8; 4]) -> bool {
    let mut inv = 0;
    let mut i = 0;
    while i < 4 {
        let mut j = i + 1;
        while j < 4 {
            if p[i] > p[j] {
                inv += 1;
            }
            j += 1;
        }
        i += 1;
    }
    inv % 2 == 1
}

/// An even permutation of 0..4 that starts with `first` (then the rest, as listed in `rest`).
const fn even(first: [u8; 2], n_first: usize, rest: [u8; 3]) -> [u8; 4] {
    let mut p = [0u8; 4];
    let mut k = 0;
    while k < n_first {
        p[k] = first[k];
        k += 1;
    }
    let mut r = 0;
    while k < 4 {
        p[k] = rest[r];
        k += 1;
        r += 1;
    }
    if parity_odd(p) {
        let t = p[2];
        p[2] = p[3];
        p[3] = t;
    }
    p
}

/// Case table over the 16 inside masks (bit i: tet vertex i is inside the lumen, value < 0).
/// Triangles wind so that `(b - a) × (c - a)` points from inside towards outside: for a lone
/// inside vertex `a` of an even permutation `(a, b, c, d)` of a positive tet the triangle
/// `(ab, ac, ad)` faces away from `a`; a lone outside vertex reverses it; for inside `{a, b}` the
/// quad `(ac, ad, bd, bc)` faces away from `a` and `b`.
const CASES: [TetCase; 16] = {
    let empty = TetCase {
        count: 0,
        tris: [[[0; 2]; 3]; 2],
        alt: [[[0; 2]; 3]; 2],
    };
    let mut out = [empty; 16];
    let mut m = 0u8;
    while m < 16 {
        let mut inside = [0u8; 4];
        let mut outside = [0u8; 4];
        let (mut ni, mut no) = (0usize, 0usize);
        let mut v = 0u8;
        while v < 4 {
            if m & (1 << v) != 0 {
                inside[ni] = v;
                ni += 1;
            } else {
                outside[no] = v;
                no += 1;
            }
            v += 1;
        }
        let mut case = empty;
        if ni == 1 {
            let p = even([inside[0], 0], 1, [outside[0], outside[1], outside[2]]);
            case.count = 1;
            case.tris[0] = [[p[0], p[1]], [p[0], p[2]], [p[0], p[3]]];
        } else if ni == 3 {
            let p = even([outside[0], 0], 1, [inside[0], inside[1], inside[2]]);
            case.count = 1;
            case.tris[0] = [[p[0], p[1]], [p[0], p[3]], [p[0], p[2]]];
        } else if ni == 2 {
            let p = even([inside[0], inside[1]], 2, [outside[0], outside[1], 0]);
            let (a, b, c, d) = (p[0], p[1], p[2], p[3]);
            case.count = 2;
            // Split along ac–bd ...
            case.tris = [[[a, c], [a, d], [b, d]], [[a, c], [b, d], [b, c]]];
            // ... or along ad–bc.
            case.alt = [[[a, d], [b, d], [b, c]], [[a, d], [b, c], [a, c]]];
        }
        out[m as usize] = case;
        m += 1;
    }
    out
};

/// What one brick produced.
struct BrickOut {
    key: u64,
    forced: u64,
    refined: u64,
    /// Codes of the surface vertices this brick owns, ascending, their positions, and the
    /// thinnest airway radius of the hash cell each lies in.
    owned_codes: Vec<u16>,
    owned_pos: Vec<Vec3>,
    owned_r: Vec<f32>,
    /// Triangles as vertex references: owner offset (3 bits, x/y/z) << 12 | local code.
    tris: Vec<[u16; 3]>,
    /// Coarse cubes other bricks must refine: (brick key, mask).
    requests: Vec<(u64, u64)>,
    evaluations: u64,
}

/// Counters describing one mesh build (extraction and simplification), for benchmarks and tests.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MeshStats {
    /// Bricks marched (each counted once, however often it was re-run).
    pub bricks: usize,
    /// Bricks that were marched only because a neighbour requested it (closure fix-ups).
    pub requested_bricks: usize,
    /// Brick runs, re-runs included.
    pub brick_runs: usize,
    /// Rounds of the closure loop (1 when the culling bound needed no fix-up).
    pub rounds: usize,
    /// Field evaluations at grid points.
    pub evaluations: u64,
    /// Triangles straight out of marching tetrahedra, before simplification.
    pub extracted_triangles: usize,
}

/// An extracted surface: positions, triangles and the extraction counters.
pub(crate) struct RawMesh {
    pub(crate) positions: Vec<Vec3>,
    /// Per vertex, the thinnest airway radius of its hash cell, mm.
    pub(crate) radii_mm: Vec<f32>,
    pub(crate) triangles: Vec<[u32; 3]>,
    pub(crate) stats: MeshStats,
}

#[inline]
fn pidx(x: i32, y: i32, z: i32) -> usize {
    ((x as usize * N) + y as usize) * N + z as usize
}

#[inline]
fn coarse_bit(c: [i32; 3]) -> u64 {
    1u64 << (((c[0] * COARSE) + c[1]) * COARSE + c[2])
}

/// Extracts the zero set of `field` as a closed, consistently wound triangle mesh.
pub(crate) fn extract(field: &LumenField) -> Result<RawMesh, MeshError> {
    let mut done: BTreeMap<u64, BrickOut> = BTreeMap::new();
    let mut brick_keys: Vec<u64> = field
        .cells()
        .iter()
        .filter(|c| c.shell)
        .map(|c| {
            let k = cell_coords(c.key);
            cell_key([
                k[0].div_euclid(CELLS),
                k[1].div_euclid(CELLS),
                k[2].div_euclid(CELLS),
            ])
        })
        .collect();
    brick_keys.sort_unstable();
    brick_keys.dedup();
    let mut jobs: Vec<(u64, u64)> = brick_keys.into_iter().map(|k| (k, 0)).collect();
    let initial: std::collections::BTreeSet<u64> = jobs.iter().map(|j| j.0).collect();
    let mut stats = MeshStats::default();
    while !jobs.is_empty() {
        stats.rounds += 1;
        stats.brick_runs += jobs.len();
        let outs: Vec<BrickOut> = jobs
            .par_iter()
            .map(|&(key, forced)| process_brick(field, key, forced))
            .collect();
        let mut requests: BTreeMap<u64, u64> = BTreeMap::new();
        for out in &outs {
            for &(k, m) in &out.requests {
                *requests.entry(k).or_insert(0) |= m;
            }
        }
        for out in outs {
            done.insert(out.key, out);
        }
        jobs = requests
            .into_iter()
            .filter_map(|(k, m)| match done.get(&k) {
                Some(d) if d.refined & m == m => None,
                Some(d) => Some((k, d.forced | m)),
                None => Some((k, m)),
            })
            .collect();
    }
    let results: Vec<BrickOut> = done.into_values().collect();
    stats.bricks = results.len();
    stats.requested_bricks = results.iter().filter(|r| !initial.contains(&r.key)).count();
    stats.evaluations = results.iter().map(|r| r.evaluations).sum();

    let mut offsets = Vec::with_capacity(results.len() + 1);
    let mut total = 0usize;
    for r in &results {
        offsets.push(total);
        total += r.owned_codes.len();
    }
    if total > u32::MAX as usize {
        return Err(MeshError::TooLarge {
            what: "vertices",
            count: total,
        });
    }
    let keys: Vec<u64> = results.iter().map(|r| r.key).collect();
    let tris: Vec<Result<Vec<[u32; 3]>, MeshError>> = results
        .par_iter()
        .map(|r| resolve(r, &results, &keys, &offsets))
        .collect();
    let mut triangles = Vec::with_capacity(results.iter().map(|r| r.tris.len()).sum());
    for t in tris {
        triangles.extend(t?);
    }
    let mut positions = Vec::with_capacity(total);
    let mut radii_mm = Vec::with_capacity(total);
    for r in &results {
        positions.extend_from_slice(&r.owned_pos);
        radii_mm.extend_from_slice(&r.owned_r);
    }
    Ok(RawMesh {
        positions,
        radii_mm,
        triangles,
        stats,
    })
}

/// Turns one brick's vertex references into global indices.
fn resolve(
    r: &BrickOut,
    results: &[BrickOut],
    keys: &[u64],
    offsets: &[usize],
) -> Result<Vec<[u32; 3]>, MeshError> {
    let b = cell_coords(r.key);
    let mut owners = [None; 8];
    for (o, slot) in owners.iter_mut().enumerate() {
        let c = corner(o as u8);
        let k = cell_key([b[0] + c[0], b[1] + c[1], b[2] + c[2]]);
        *slot = keys.binary_search(&k).ok();
    }
    let mut out = Vec::with_capacity(r.tris.len());
    for t in &r.tris {
        let mut tri = [0u32; 3];
        for (slot, &v) in tri.iter_mut().zip(t) {
            let owner = owners[(v >> 12) as usize];
            let code = v & 0xfff;
            let found = owner.and_then(|oi| {
                results[oi]
                    .owned_codes
                    .binary_search(&code)
                    .ok()
                    .map(|pos| offsets[oi] + pos)
            });
            match found {
                Some(g) => *slot = g as u32,
                None => {
                    return Err(MeshError::Unclosed {
                        brick: b,
                        detail: "a surface vertex on a brick face was not produced by its owner",
                    });
                }
            }
        }
        out.push(tri);
    }
    Ok(out)
}

/// Samples, refines and marches one brick.
fn process_brick(field: &LumenField, key: u64, forced: u64) -> BrickOut {
    let h = field.voxel_mm();
    let b = cell_coords(key);
    let base = [b[0] * BRICK, b[1] * BRICK, b[2] * BRICK];
    // Plans of the cells owning the brick's grid points: local cell index 0..=CELLS per axis
    // (index CELLS holds only the far faces, owned by the next bricks).
    const NC: usize = CELLS as usize + 1;
    let mut plans: [Option<&Plan>; NC * NC * NC] = [None; NC * NC * NC];
    let mut shell = [false; NC * NC * NC];
    let mut lipschitz = 1.0f32;
    let c0 = [b[0] * CELLS, b[1] * CELLS, b[2] * CELLS];
    for i in 0..NC {
        for j in 0..NC {
            for k in 0..NC {
                let slot = (i * NC + j) * NC + k;
                let cell = field.cell(cell_key([
                    c0[0] + i as i32,
                    c0[1] + j as i32,
                    c0[2] + k as i32,
                ]));
                if let Some(c) = cell {
                    plans[slot] = Some(&c.plan);
                    shell[slot] = c.shell;
                    lipschitz = lipschitz.max(c.plan.lipschitz);
                }
            }
        }
    }
    let amp = field.undulation_amplitude_mm();
    // A corner value further than `refine_mm` from zero proves that the half of the coarse cube
    // nearest to it keeps its sign (Lipschitz bound over the largest corner distance √3·h, plus
    // twice the noise amplitude, which is bounded but not Lipschitz-bounded).
    let refine_mm = lipschitz * 3f32.sqrt() * h + 2.0 * amp + 1e-3 * h;
    // Beyond this the noise cannot flip a sign or matter to refinement, so it is skipped.
    let noise_band_mm = refine_mm + 2.0 * amp;

    // Grid values: NaN = not yet known, ±∞ = only the sign is known (proved from a coarse
    // neighbour, see `sign_or_value`), otherwise the exact field value.
    let mut val = [f32::NAN; N * N * N];
    let evaluations = std::cell::Cell::new(0u64);
    let count = || evaluations.set(evaluations.get() + 1);
    let slot_of = |x: i32, y: i32, z: i32| {
        (((x / CELL) as usize * NC) + (y / CELL) as usize) * NC + (z / CELL) as usize
    };
    // The field at a brick-local grid point, with the plan of the cell that owns it.
    let compute = |x: i32, y: i32, z: i32| -> f32 {
        let p = Vec3::new(
            (base[0] + x) as f32 * h,
            (base[1] + y) as f32 * h,
            (base[2] + z) as f32 * h,
        );
        let v = match plans[slot_of(x, y, z)] {
            Some(plan) => field.eval_plan(plan, p, noise_band_mm).0,
            None => LumenField::FAR_MM,
        };
        if v == 0.0 { 1e-12 * h } else { v }
    };
    let eval = |x: i32, y: i32, z: i32, val: &mut [f32; N * N * N]| {
        let i = pidx(x, y, z);
        if !val[i].is_finite() {
            val[i] = compute(x, y, z);
            count();
        }
        val[i]
    };
    // The sign of the field at a grid point (as ±∞) when a coarse grid point of the same hash
    // cell proves it, else its exact value. The field of one plan is `lipschitz`-Lipschitz apart
    // from the undulation, which moves values by at most its amplitude (twice, between two
    // points), so a coarse value further than `lipschitz × distance + 2 × amplitude` from zero
    // fixes the sign here. Where the proof holds the sign is the true one, so the mesh is the
    // same as with every point evaluated; the exact value is fetched later only for the corners
    // of crossed edges. The proof uses only global lattice values and the owning cell's plan,
    // so a point shared by two bricks gets the same sign in both.
    let sign_or_value = |x: i32, y: i32, z: i32, val: &mut [f32; N * N * N]| -> f32 {
        let i = pidx(x, y, z);
        if !val[i].is_nan() {
            return val[i];
        }
        let odd = [x & 1, y & 1, z & 1];
        let n_odd = odd[0] + odd[1] + odd[2];
        if n_odd > 0 {
            let lipschitz = plans[slot_of(x, y, z)].map_or(1.0, |p| p.lipschitz);
            let bound = lipschitz * (n_odd as f32).sqrt() * h + 2.0 * amp + 1e-3 * h;
            // The coarse points around (x, y, z) inside its cell, low corner first.
            for c in 0..8u8 {
                let o = corner(c);
                if (o[0] > odd[0]) || (o[1] > odd[1]) || (o[2] > odd[2]) {
                    continue;
                }
                let q = [
                    x - odd[0] + 2 * o[0],
                    y - odd[1] + 2 * o[1],
                    z - odd[2] + 2 * o[2],
                ];
                // Stay in the owning cell (cells start at multiples of CELL, bricks too).
                if (o[0] == 1 && q[0] % CELL == 0)
                    || (o[1] == 1 && q[1] % CELL == 0)
                    || (o[2] == 1 && q[2] % CELL == 0)
                {
                    continue;
                }
                let qi = pidx(q[0], q[1], q[2]);
                let vq = if val[qi].is_finite() {
                    val[qi]
                } else {
                    let v = compute(q[0], q[1], q[2]);
                    val[qi] = v;
                    count();
                    v
                };
                if vq.abs() > bound {
                    val[i] = if vq < 0.0 {
                        f32::NEG_INFINITY
                    } else {
                        f32::INFINITY
                    };
                    return val[i];
                }
            }
        }
        let v = compute(x, y, z);
        val[i] = v;
        count();
        v
    };

    // Coarse sampling of the cells the surface can reach, and the initial refinement.
    let mut refined = forced;
    for cx in 0..COARSE {
        for cy in 0..COARSE {
            for cz in 0..COARSE {
                let per = CELL / 2;
                let slot =
                    (((cx / per) as usize * NC) + (cy / per) as usize) * NC + (cz / per) as usize;
                if !shell[slot] {
                    continue;
                }
                let mut neg = false;
                let mut pos = false;
                let mut near = false;
                for c in 0..8u8 {
                    let o = corner(c);
                    let v = eval(2 * (cx + o[0]), 2 * (cy + o[1]), 2 * (cz + o[2]), &mut val);
                    neg |= v < 0.0;
                    pos |= v >= 0.0;
                    near |= v.abs() <= refine_mm;
                }
                if (neg && pos) || near {
                    refined |= coarse_bit([cx, cy, cz]);
                }
            }
        }
    }

    // Closure: refine across every face or edge line whose signs differ.
    let mut requests: BTreeMap<u64, u64> = BTreeMap::new();
    let mut checked = 0u64;
    loop {
        let fresh = refined & !checked;
        if fresh == 0 {
            break;
        }
        checked |= fresh;
        let mut add = 0u64;
        for ci in 0..64u32 {
            if fresh & (1u64 << ci) == 0 {
                continue;
            }
            let c = [(ci / 16) as i32, ((ci / 4) % 4) as i32, (ci % 4) as i32];
            let o = [2 * c[0], 2 * c[1], 2 * c[2]];
            for x in 0..3 {
                for y in 0..3 {
                    for z in 0..3 {
                        sign_or_value(o[0] + x, o[1] + y, o[2] + z, &mut val);
                    }
                }
            }
            let sign = |x: i32, y: i32, z: i32| val[pidx(o[0] + x, o[1] + y, o[2] + z)] < 0.0;
            let mut need = |d: [i32; 3], add: &mut u64| {
                let n = [c[0] + d[0], c[1] + d[1], c[2] + d[2]];
                let bo = [
                    n[0].div_euclid(COARSE),
                    n[1].div_euclid(COARSE),
                    n[2].div_euclid(COARSE),
                ];
                let local = [
                    n[0].rem_euclid(COARSE),
                    n[1].rem_euclid(COARSE),
                    n[2].rem_euclid(COARSE),
                ];
                if bo == [0, 0, 0] {
                    *add |= coarse_bit(local);
                } else {
                    let k = cell_key([b[0] + bo[0], b[1] + bo[1], b[2] + bo[2]]);
                    *requests.entry(k).or_insert(0) |= coarse_bit(local);
                }
            };
            // Faces: axis a, side s (0 = low, 2 = high).
            for a in 0..3 {
                for s in [0, 2] {
                    let mut neg = false;
                    let mut pos = false;
                    for i in 0..3 {
                        for j in 0..3 {
                            let mut q = [0; 3];
                            q[a] = s;
                            q[(a + 1) % 3] = i;
                            q[(a + 2) % 3] = j;
                            if sign(q[0], q[1], q[2]) {
                                neg = true;
                            } else {
                                pos = true;
                            }
                        }
                    }
                    if neg && pos {
                        let mut d = [0; 3];
                        d[a] = if s == 0 { -1 } else { 1 };
                        need(d, &mut add);
                    }
                }
            }
            // Edge lines along axis a at sides (sb, sc) of the other two axes.
            for a in 0..3 {
                let (ab, ac) = ((a + 1) % 3, (a + 2) % 3);
                for sb in [0, 2] {
                    for sc in [0, 2] {
                        let mut neg = false;
                        let mut pos = false;
                        for i in 0..3 {
                            let mut q = [0; 3];
                            q[a] = i;
                            q[ab] = sb;
                            q[ac] = sc;
                            if sign(q[0], q[1], q[2]) {
                                neg = true;
                            } else {
                                pos = true;
                            }
                        }
                        if neg && pos {
                            let db = if sb == 0 { -1 } else { 1 };
                            let dc = if sc == 0 { -1 } else { 1 };
                            for (eb, ec) in [(db, 0), (0, dc), (db, dc)] {
                                let mut d = [0; 3];
                                d[ab] = eb;
                                d[ac] = ec;
                                need(d, &mut add);
                            }
                        }
                    }
                }
            }
        }
        refined |= add;
    }

    // March every fine cube of the refined coarse cubes.
    let mut vid = [u16::MAX; 4096];
    let mut owned_codes: Vec<u16> = Vec::new();
    let mut owned_pos: Vec<Vec3> = Vec::new();
    let mut owned_r: Vec<f32> = Vec::new();
    let mut tris: Vec<[u16; 3]> = Vec::new();
    let edge_ref = |lo: [i32; 3], dir: u8| -> u16 {
        let owner = u16::from(lo[0] == BRICK)
            | (u16::from(lo[1] == BRICK) << 1)
            | (u16::from(lo[2] == BRICK) << 2);
        let l = [lo[0] % BRICK, lo[1] % BRICK, lo[2] % BRICK];
        let code = ((((l[0] * BRICK) + l[1]) * BRICK + l[2]) * 8) as u16 + u16::from(dir);
        (owner << 12) | code
    };
    let edge_pos = |lo: [i32; 3], dir: u8, f0: f32, f1: f32| -> Vec3 {
        let t = (f0 / (f0 - f1)).clamp(EDGE_EPS, 1.0 - EDGE_EPS);
        let d = corner(dir);
        Vec3::new(
            ((base[0] + lo[0]) as f32 + d[0] as f32 * t) * h,
            ((base[1] + lo[1]) as f32 + d[1] as f32 * t) * h,
            ((base[2] + lo[2]) as f32 + d[2] as f32 * t) * h,
        )
    };
    for ci in 0..64u32 {
        if refined & (1u64 << ci) == 0 {
            continue;
        }
        let c = [(ci / 16) as i32, ((ci / 4) % 4) as i32, (ci % 4) as i32];
        for sub in 0..8u8 {
            let so = corner(sub);
            let cube = [2 * c[0] + so[0], 2 * c[1] + so[1], 2 * c[2] + so[2]];
            let mut f = [0.0f32; 8];
            let mut mask = 0u8;
            for k in 0..8u8 {
                let o = corner(k);
                f[k as usize] = val[pidx(cube[0] + o[0], cube[1] + o[1], cube[2] + o[2])];
                if f[k as usize] < 0.0 {
                    mask |= 1 << k;
                }
            }
            if mask == 0 || mask == 0xff {
                continue;
            }
            // Exact values at the corners of crossed tetrahedron edges (corner pairs whose bits
            // nest, see `TETS`), where only the sign was known.
            for k in 0..8u8 {
                if f[k as usize].is_finite() {
                    continue;
                }
                let crossed = (0..8u8)
                    .any(|j| (j & k == j || j & k == k) && ((mask >> j) & 1) != ((mask >> k) & 1));
                if crossed {
                    let o = corner(k);
                    f[k as usize] = eval(cube[0] + o[0], cube[1] + o[1], cube[2] + o[2], &mut val);
                }
            }
            for tet in &TETS {
                let mut tmask = 0usize;
                for (i, &v) in tet.iter().enumerate() {
                    if f[v as usize] < 0.0 {
                        tmask |= 1 << i;
                    }
                }
                let case = &CASES[tmask];
                if case.count == 0 {
                    continue;
                }
                // The surface vertex on tet edge (i, j): its reference and position.
                let mut vertex = |e: [u8; 2]| -> (u16, Vec3) {
                    let (mut ca, mut cb) = (tet[e[0] as usize], tet[e[1] as usize]);
                    if ca & cb != ca {
                        std::mem::swap(&mut ca, &mut cb);
                    }
                    let oa = corner(ca);
                    let lo = [cube[0] + oa[0], cube[1] + oa[1], cube[2] + oa[2]];
                    let dir = ca ^ cb;
                    let r = edge_ref(lo, dir);
                    let p = edge_pos(lo, dir, f[ca as usize], f[cb as usize]);
                    if r >> 12 == 0 && vid[r as usize] == u16::MAX {
                        vid[r as usize] = owned_codes.len() as u16;
                        owned_codes.push(r);
                        owned_pos.push(p);
                        let slot = (((lo[0] / CELL) as usize * NC) + (lo[1] / CELL) as usize) * NC
                            + (lo[2] / CELL) as usize;
                        owned_r.push(plans[slot].map_or(f32::INFINITY, |pl| pl.r_min_mm));
                    }
                    (r, p)
                };
                let mut tri_set = case.tris;
                if case.count == 2 {
                    // Split the quad along its shorter diagonal.
                    let [[ac, _, bd], _] = case.tris;
                    let [[ad, _, bc], _] = case.alt;
                    let d1 = vertex(ac).1.distance_squared(vertex(bd).1);
                    let d2 = vertex(ad).1.distance_squared(vertex(bc).1);
                    if d2 < d1 {
                        tri_set = case.alt;
                    }
                }
                for t in &tri_set[..case.count as usize] {
                    tris.push([vertex(t[0]).0, vertex(t[1]).0, vertex(t[2]).0]);
                }
            }
        }
    }
    // Owned codes ascending, for binary search by the bricks that refer to them.
    let mut order: Vec<usize> = (0..owned_codes.len()).collect();
    order.sort_unstable_by_key(|&i| owned_codes[i]);
    let owned_pos = order.iter().map(|&i| owned_pos[i]).collect();
    let owned_r = order.iter().map(|&i| owned_r[i]).collect();
    owned_codes.sort_unstable();

    BrickOut {
        key,
        forced,
        refined,
        owned_codes,
        owned_pos,
        owned_r,
        tris,
        requests: requests.into_iter().collect(),
        evaluations: evaluations.get(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tetrahedra_tile_the_cube_with_positive_orientation() {
        let mut volume = 0;
        for t in TETS {
            let p: Vec<[i32; 3]> = t.iter().map(|&c| corner(c)).collect();
            let u = [p[1][0] - p[0][0], p[1][1] - p[0][1], p[1][2] - p[0][2]];
            let v = [p[2][0] - p[0][0], p[2][1] - p[0][1], p[2][2] - p[0][2]];
            let w = [p[3][0] - p[0][0], p[3][1] - p[0][1], p[3][2] - p[0][2]];
            let det = u[0] * (v[1] * w[2] - v[2] * w[1]) - u[1] * (v[0] * w[2] - v[2] * w[0])
                + u[2] * (v[0] * w[1] - v[1] * w[0]);
            assert_eq!(det, 1, "tet {t:?} must be positive and of volume 1/6");
            volume += det;
            // Every edge runs from a corner to a corner whose bits contain it.
            for i in 0..4 {
                for j in i + 1..4 {
                    let (a, b) = (t[i], t[j]);
                    assert!(a & b == a || a & b == b, "edge {a}-{b} is not monotone");
                }
            }
        }
        assert_eq!(volume, 6);
    }

    #[test]
    fn case_triangles_face_from_inside_to_outside() {
        // A unit positive tet; value -1 at inside vertices, +1 outside (midpoint vertices).
        let v = [Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::Z];
        for (mask, case) in CASES.iter().enumerate().take(15).skip(1) {
            let inside: Vec<usize> = (0..4).filter(|i| mask & (1 << i) != 0).collect();
            let outside: Vec<usize> = (0..4).filter(|i| mask & (1 << i) == 0).collect();
            let centre_in = inside.iter().map(|&i| v[i]).sum::<Vec3>() / inside.len() as f32;
            let centre_out = outside.iter().map(|&i| v[i]).sum::<Vec3>() / outside.len() as f32;
            let n = if inside.len() == 2 { 2 } else { 1 };
            let splits: &[[[[u8; 2]; 3]; 2]] = if n == 2 {
                &[case.tris, case.alt]
            } else {
                &[case.tris]
            };
            for tris in splits {
                for t in &tris[..n] {
                    let p: Vec<Vec3> = t
                        .iter()
                        .map(|e| (v[e[0] as usize] + v[e[1] as usize]) * 0.5)
                        .collect();
                    let normal = (p[1] - p[0]).cross(p[2] - p[0]);
                    assert!(normal.length() > 1e-6, "mask {mask}: degenerate");
                    assert!(
                        normal.dot(centre_out - centre_in) > 0.0,
                        "mask {mask}: triangle {t:?} faces inwards"
                    );
                    for e in t {
                        let (a, b) = (e[0] as usize, e[1] as usize);
                        assert_ne!(
                            mask & (1 << a) != 0,
                            mask & (1 << b) != 0,
                            "edge not crossed"
                        );
                    }
                }
            }
            assert_eq!(case.count as usize, if inside.len() == 2 { 2 } else { 1 });
        }
        assert_eq!(CASES[0].count, 0);
        assert_eq!(CASES[15].count, 0);
    }
}
