//! Topology-preserving simplification of the extracted surface.
//!
//! Marching tetrahedra on a uniform grid puts about seven triangles on every voxel face's worth
//! of surface, many of them slivers, whatever the local curvature: the trachea gets the same
//! density as a 2 mm bronchiole. The ray caster renders every triangle, so the mesh is reduced
//! here by half-edge collapses ordered by quadric error (Garland & Heckbert 1997), keeping the
//! surviving vertices exactly where the extractor put them (on the surface).
//!
//! A collapse of `v` into its neighbour `u` is made only if
//! - the link condition holds (`u` and `v` share exactly the two neighbours opposite their
//!   edge), which keeps a closed 2-manifold closed and manifold (Dey et al. 1999);
//! - the area-weighted mean squared distance of `u` to the planes of the original triangles
//!   merged into both stays below the local tolerance squared (a fraction of the airway radius,
//!   capped in millimetres, so a 2 mm bronchiole stays round and rings and mucosa keep their
//!   relief);
//! - no moved triangle flips or turns more than 45° from the fan it replaces, none becomes a
//!   worse sliver than the ones it replaces (below radius ratio 0.15), and no edge grows past
//!   `max_edge_mm`.
//!
//! Work is split into cubic regions processed in parallel; vertices used by triangles of two
//! regions stay fixed. A second pass with the regions shifted by half their size frees those
//! seams. Regions are processed in key order with a deterministic priority order (cost, then
//! vertex ids), so the result does not depend on the thread count.

use std::sync::atomic::{AtomicU32, Ordering};

use glam::{DVec3, Vec3};
use rayon::prelude::*;

/// Quadric of squared plane distances, `pᵀ A p + 2 bᵀ p + c`, stored as
/// `[a00, a01, a02, a11, a12, a22, b0, b1, b2, c]`.
type Quadric = [f64; 10];

fn plane_quadric(n: DVec3, d: f64, w: f64) -> Quadric {
    [
        w * n.x * n.x,
        w * n.x * n.y,
        w * n.x * n.z,
        w * n.y * n.y,
        w * n.y * n.z,
        w * n.z * n.z,
        w * n.x * d,
        w * n.y * d,
        w * n.z * d,
        w * d * d,
    ]
}

/// The area-weighted quadric of a triangle's plane and its weight (twice its area), or `None`
/// for a degenerate triangle.
#[inline]
fn triangle_quadric([a, b, c]: [DVec3; 3]) -> Option<(Quadric, f64)> {
    let n = (b - a).cross(c - a);
    let area2 = n.length();
    if area2 <= 0.0 {
        return None;
    }
    let n = n / area2;
    Some((plane_quadric(n, -n.dot(a), area2), area2))
}

/// Each vertex's quadric and weight summed over `tris` in their order (indices into `pos_d`).
fn local_quadrics(tris: &[[u32; 3]], pos_d: &[DVec3]) -> (Vec<Quadric>, Vec<f64>) {
    let mut q = vec![[0.0f64; 10]; pos_d.len()];
    let mut w = vec![0.0f64; pos_d.len()];
    for t in tris {
        if let Some((tq, area2)) = triangle_quadric(t.map(|i| pos_d[i as usize])) {
            for &v in t {
                add(&mut q[v as usize], &tq);
                w[v as usize] += area2;
            }
        }
    }
    (q, w)
}

/// Adds every triangle's quadric to those of its seam (`shared`) vertices, in triangle order.
fn add_seam_quadrics(
    positions: &[Vec3],
    tris: &[[u32; 3]],
    shared: &[bool],
    quadrics: &mut [Quadric],
    weights: &mut [f64],
) {
    for t in tris {
        if !t.iter().any(|&v| shared[v as usize]) {
            continue;
        }
        let Some((q, area2)) = triangle_quadric(t.map(|i| positions[i as usize].as_dvec3())) else {
            continue;
        };
        for &v in t {
            if shared[v as usize] {
                add(&mut quadrics[v as usize], &q);
                weights[v as usize] += area2;
            }
        }
    }
}

fn add(a: &mut Quadric, b: &Quadric) {
    for (x, y) in a.iter_mut().zip(b) {
        *x += *y;
    }
}

fn eval(q: &Quadric, p: DVec3) -> f64 {
    let [a00, a01, a02, a11, a12, a22, b0, b1, b2, c] = *q;
    let ax = a00 * p.x + a01 * p.y + a02 * p.z;
    let ay = a01 * p.x + a11 * p.y + a12 * p.z;
    let az = a02 * p.x + a12 * p.y + a22 * p.z;
    (p.x * ax + p.y * ay + p.z * az + 2.0 * (b0 * p.x + b1 * p.y + b2 * p.z) + c).max(0.0)
}

/// Radius ratio-like quality in (0, 1]: 1 for an equilateral triangle, 0 for a degenerate one.
fn quality(a: Vec3, b: Vec3, c: Vec3) -> f32 {
    let area2 = (b - a).cross(c - a).length();
    let sum = (b - a).length_squared() + (c - b).length_squared() + (a - c).length_squared();
    if sum > 0.0 {
        2.0 * 3f32.sqrt() * area2 / sum
    } else {
        0.0
    }
}

/// Settings of one simplification.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Settings {
    /// Edge of a parallel work region, mm.
    pub(crate) region_mm: f32,
    /// No edge may grow longer than this, mm.
    pub(crate) max_edge_mm: f32,
}

/// Simplifies a closed manifold mesh; `tolerance_mm[v]` is the allowed error near `v`.
/// Returns the new positions and triangles (vertices renumbered, unused ones dropped).
pub(crate) fn simplify(
    positions: Vec<Vec3>,
    triangles: Vec<[u32; 3]>,
    tolerance_mm: &[f32],
    settings: Settings,
) -> (Vec<Vec3>, Vec<[u32; 3]>) {
    let nv = positions.len();
    let mut tris = triangles;
    // Quadrics of the original surface, carried through both passes. The first pass's regions
    // sum their own vertices' quadrics (every triangle of a vertex that is not on a seam lies in
    // its region, in the same global order), so only the seam vertices are summed here, beside
    // the regions; the sums are the ones one loop over all triangles would give, bit for bit.
    let mut quadrics = vec![[0.0f64; 10]; nv];
    let mut weights = vec![0.0f64; nv];
    let mut alive = vec![true; nv];
    // Region-local vertex numbers; each free vertex belongs to one region, so the regions write
    // disjoint entries (and reset them when done).
    let local_of: Vec<AtomicU32> = (0..nv).map(|_| AtomicU32::new(u32::MAX)).collect();
    for (pass, shift) in [0.0, 0.5].into_iter().enumerate() {
        let (regions, shared) = region_groups(&positions, &tris, settings.region_mm, shift);
        let first = pass == 0;
        let run_regions = |quadrics: Option<(&[Quadric], &[f64])>| -> Vec<RegionOut> {
            let ctx = Context {
                positions: &positions,
                quadrics,
                tolerance_mm,
                tris: &tris,
                shared: &shared,
                local_of: &local_of,
                settings,
            };
            regions
                .par_iter()
                .map(|g| simplify_region(&ctx, g))
                .collect()
        };
        let outs = if first {
            let (outs, ()) = rayon::join(
                || run_regions(None),
                || add_seam_quadrics(&positions, &tris, &shared, &mut quadrics, &mut weights),
            );
            outs
        } else {
            run_regions(Some((&quadrics, &weights)))
        };
        let mut next = Vec::with_capacity(tris.len());
        for out in outs {
            next.extend(out.tris);
            for v in out.removed {
                alive[v as usize] = false;
            }
            for (v, q, w) in out.merged {
                quadrics[v as usize] = q;
                weights[v as usize] = w;
            }
        }
        tris = next;
    }
    // Renumber the survivors in their original order.
    let mut used = vec![false; nv];
    for t in &tris {
        for &v in t {
            used[v as usize] = true;
        }
    }
    let mut remap = vec![u32::MAX; nv];
    let mut out_pos = Vec::new();
    for (v, p) in positions.iter().enumerate() {
        if alive[v] && used[v] {
            remap[v] = out_pos.len() as u32;
            out_pos.push(*p);
        }
    }
    let out_tris = tris.iter().map(|t| t.map(|v| remap[v as usize])).collect();
    (out_pos, out_tris)
}

/// One region's triangles (indices into the global triangle list) and its frozen vertices.
struct Region {
    tris: Vec<u32>,
    /// Vertices also used by other regions' triangles, ascending.
    frozen_global: Vec<u32>,
}

/// Groups triangles by the region holding their centroid, in region key order (x, then y, then
/// z) and triangle order within a region; also returns which vertices are used by more than one
/// region.
fn region_groups(
    positions: &[Vec3],
    tris: &[[u32; 3]],
    region_mm: f32,
    shift: f32,
) -> (Vec<Region>, Vec<bool>) {
    if tris.is_empty() {
        return (Vec::new(), vec![false; positions.len()]);
    }
    // The regions' span, from the vertices' box widened by one region each way: a centroid's
    // rounding cannot take it further.
    let (lo_mm, hi_mm) = positions
        .par_iter()
        .fold(
            || (Vec3::MAX, Vec3::MIN),
            |(lo, hi), &p| (lo.min(p), hi.max(p)),
        )
        .reduce(
            || (Vec3::MAX, Vec3::MIN),
            |(a, b), (c, d)| (a.min(c), b.max(d)),
        );
    let cell = |c: Vec3| (c / region_mm + Vec3::splat(shift)).floor().as_ivec3();
    let lo = cell(lo_mm) - 1;
    let dims = (cell(hi_mm) + 1 - lo).as_i64vec3() + 1;
    let (dy, dz) = (dims.y as u64, dims.z as u64);
    let keys: Vec<u64> = tris
        .par_iter()
        .map(|t| {
            let c =
                (positions[t[0] as usize] + positions[t[1] as usize] + positions[t[2] as usize])
                    / 3.0;
            let r = (cell(c) - lo).as_u64vec3();
            (r.x * dy + r.y) * dz + r.z
        })
        .collect();
    const UNSET: u64 = u64::MAX - 1;
    let mut vregion = vec![UNSET; positions.len()];
    for (t, &k) in tris.iter().zip(&keys) {
        for &v in t {
            let r = &mut vregion[v as usize];
            if *r == UNSET {
                *r = k;
            } else if *r != k {
                *r = u64::MAX;
            }
        }
    }
    let shared: Vec<bool> = vregion.iter().map(|&r| r == u64::MAX).collect();
    drop(vregion);
    let order = sort_by_key(&keys, (dims.x * dims.y * dims.z) as u64);
    // Region boundaries in `order`, then each region's frozen vertices, in parallel.
    let mut starts: Vec<usize> = (0..order.len())
        .filter(|&i| i == 0 || keys[order[i] as usize] != keys[order[i - 1] as usize])
        .collect();
    starts.push(order.len());
    let groups = starts
        .par_windows(2)
        .map(|w| {
            let members = order[w[0]..w[1]].to_vec();
            let mut frozen: Vec<u32> = members
                .iter()
                .flat_map(|&t| tris[t as usize])
                .filter(|&v| shared[v as usize])
                .collect();
            frozen.sort_unstable();
            frozen.dedup();
            Region {
                tris: members,
                frozen_global: frozen,
            }
        })
        .collect();
    (groups, shared)
}

/// The indices `0..keys.len()` sorted by `(keys[i], i)`, where every key is below `key_count`:
/// a counting sort when the key range is not much larger than the list (always, for a mesh:
/// the regions span the airway's box), a comparison sort otherwise.
fn sort_by_key(keys: &[u64], key_count: u64) -> Vec<u32> {
    if key_count <= (4 * keys.len() as u64).max(1 << 16) {
        let mut start = vec![0u32; key_count as usize + 1];
        for &k in keys {
            start[k as usize + 1] += 1;
        }
        for i in 1..start.len() {
            start[i] += start[i - 1];
        }
        let mut order = vec![0u32; keys.len()];
        for (i, &k) in keys.iter().enumerate() {
            let slot = &mut start[k as usize];
            order[*slot as usize] = i as u32;
            *slot += 1;
        }
        order
    } else {
        let mut pairs: Vec<(u64, u32)> = keys
            .iter()
            .enumerate()
            .map(|(i, &k)| (k, i as u32))
            .collect();
        pairs.par_sort_unstable();
        pairs.into_iter().map(|(_, i)| i).collect()
    }
}

/// The shared, read-only state of one simplification pass.
struct Context<'a> {
    positions: &'a [Vec3],
    /// The quadrics and their weights of every live vertex; `None` in the first pass, whose
    /// regions sum their free vertices' own.
    quadrics: Option<(&'a [Quadric], &'a [f64])>,
    tolerance_mm: &'a [f32],
    tris: &'a [[u32; 3]],
    shared: &'a [bool],
    local_of: &'a [AtomicU32],
    settings: Settings,
}

/// What one region produced.
struct RegionOut {
    /// Surviving triangles, global vertex ids.
    tris: Vec<[u32; 3]>,
    /// Global ids of the vertices collapsed away.
    removed: Vec<u32>,
    /// Accumulated quadrics of the vertices that absorbed others (in the first pass, of every
    /// free survivor).
    merged: Vec<(u32, Quadric, f64)>,
}

/// Largest fan a vertex may have; larger fans are left alone (and collapses that would make
/// one are refused), which keeps the per-vertex triangle lists in one flat array.
const FAN: usize = 16;

/// Quadric-error simplification of one region with its frozen seam vertices.
///
/// Rather than a priority queue (several times slower here), a few sweeps over the vertices in
/// a fixed order with a rising error threshold: a vertex next to a collapse waits for the next
/// sweep, which approximates cheapest-first order (as in Sp4cerat's fast quadric simplifier).
fn simplify_region(ctx: &Context<'_>, region: &Region) -> RegionOut {
    // Local numbering: the frozen vertices first (ascending), then the others as met.
    let mut global: Vec<u32> = region.frozen_global.clone();
    let n_frozen = global.len();
    let mut tris: Vec<[u32; 3]> = Vec::with_capacity(region.tris.len());
    for &t in &region.tris {
        let mut lt = [0u32; 3];
        for (slot, &g) in lt.iter_mut().zip(&ctx.tris[t as usize]) {
            *slot = if ctx.shared[g as usize] {
                region.frozen_global.binary_search(&g).unwrap_or(0) as u32
            } else {
                let cell = &ctx.local_of[g as usize];
                let l = cell.load(Ordering::Relaxed);
                if l == u32::MAX {
                    let l = global.len() as u32;
                    cell.store(l, Ordering::Relaxed);
                    global.push(g);
                    l
                } else {
                    l
                }
            };
        }
        tris.push(lt);
    }
    for &g in &global[n_frozen..] {
        ctx.local_of[g as usize].store(u32::MAX, Ordering::Relaxed);
    }
    let n = global.len();
    let pos: Vec<Vec3> = global.iter().map(|&g| ctx.positions[g as usize]).collect();
    let pos_d: Vec<DVec3> = pos.iter().map(|p| p.as_dvec3()).collect();
    let (mut q, mut w): (Vec<Quadric>, Vec<f64>) = match ctx.quadrics {
        Some((quadrics, weights)) => (
            global.iter().map(|&g| quadrics[g as usize]).collect(),
            global.iter().map(|&g| weights[g as usize]).collect(),
        ),
        // Complete for the free vertices; the frozen ones' partial sums are never read.
        None => local_quadrics(&tris, &pos_d),
    };
    // Each vertex's own quadric error at its own position (vertices never move).
    let mut own: Vec<f64> = (0..n).map(|v| eval(&q[v], pos_d[v])).collect();
    let tol2: Vec<f64> = global
        .iter()
        .map(|&g| f64::from(ctx.tolerance_mm[g as usize]).powi(2))
        .collect();
    let mut frozen: Vec<bool> = (0..n).map(|v| v < n_frozen).collect();
    // Flat fans: the triangles around each vertex, at most FAN of them.
    let mut fan = vec![0u32; n * FAN];
    let mut fan_len = vec![0u8; n];
    for (ti, t) in tris.iter().enumerate() {
        for &v in t {
            let v = v as usize;
            let len = fan_len[v] as usize;
            if len < FAN {
                fan[v * FAN + len] = ti as u32;
                fan_len[v] += 1;
            } else {
                frozen[v] = true;
            }
        }
    }
    let mut tri_alive = vec![true; tris.len()];
    let mut alive = vec![true; n];
    let mut dirty = vec![false; n];
    let mut settled = vec![false; n];
    let mut removed = Vec::new();
    let mut touched = vec![false; n];
    let max_edge2 = ctx.settings.max_edge_mm * ctx.settings.max_edge_mm;

    // The neighbours of `v` in a closed oriented fan: the vertex after `v` in each triangle.
    let ring = |fan: &[u32], fan_len: &[u8], tris: &[[u32; 3]], v: usize, out: &mut [u32; FAN]| {
        let len = fan_len[v] as usize;
        for (slot, &t) in out.iter_mut().zip(&fan[v * FAN..v * FAN + len]) {
            let tri = tris[t as usize];
            let k = if tri[0] as usize == v {
                1
            } else if tri[1] as usize == v {
                2
            } else {
                0
            };
            *slot = tri[k];
        }
        len
    };
    let mut nv = [0u32; FAN];
    let mut nu = [0u32; FAN];
    let mut cands: Vec<(f64, u32)> = Vec::with_capacity(FAN);
    // Error thresholds of the sweeps, as fractions of the tolerance squared.
    const SCHEDULE: [f64; 6] = [1.0 / 16.0, 0.25, 1.0, 1.0, 1.0, 1.0];
    for (pass, &fraction) in SCHEDULE.iter().enumerate() {
        dirty.iter_mut().for_each(|d| *d = false);
        let mut collapses = 0usize;
        for v in 0..n {
            if !alive[v] || frozen[v] || dirty[v] || settled[v] {
                continue;
            }
            let len_v = ring(&fan, &fan_len, &tris, v, &mut nv);
            cands.clear();
            let mut waiting = false;
            for &u in &nv[..len_v] {
                let u = u as usize;
                if frozen[u] || dirty[u] {
                    waiting |= dirty[u];
                    continue;
                }
                let ws = w[v] + w[u];
                let c = if ws > 0.0 {
                    (eval(&q[v], pos_d[u]) + own[u]) / ws
                } else {
                    0.0
                };
                if c <= fraction * tol2[v].min(tol2[u]) {
                    cands.push((c, u as u32));
                }
            }
            cands.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            let mut done = None;
            let mut fan_shape: Option<(Vec3, f32)> = None;
            for &(_, u) in cands.iter().take(2) {
                let u = u as usize;
                if fan_len[u] as usize + len_v > FAN + 4 {
                    continue;
                }
                let len_u = ring(&fan, &fan_len, &tris, u, &mut nu);
                let common = nv[..len_v]
                    .iter()
                    .filter(|x| nu[..len_u].contains(x))
                    .count();
                if common != 2 {
                    continue;
                }
                let fan_v = &fan[v * FAN..v * FAN + len_v];
                let p_to = pos[u];
                // The fan's mean normal and worst quality, shared by both candidates.
                let (around, min_quality) = *fan_shape.get_or_insert_with(|| {
                    let mut around = Vec3::ZERO;
                    let mut worst_old = 1.0f32;
                    for &t in fan_v {
                        let [a, b, c] = tris[t as usize].map(|i| pos[i as usize]);
                        around += (b - a).cross(c - a);
                        worst_old = worst_old.min(quality(a, b, c));
                    }
                    (around.normalize_or_zero(), worst_old.min(0.15))
                });
                let ok = fan_v.iter().all(|&t| {
                    let tri = tris[t as usize];
                    if tri.contains(&(u as u32)) {
                        return true;
                    }
                    let old = tri.map(|i| pos[i as usize]);
                    let new = tri.map(|i| {
                        if i as usize == v {
                            p_to
                        } else {
                            pos[i as usize]
                        }
                    });
                    let n_old = (old[1] - old[0]).cross(old[2] - old[0]);
                    let n_new = (new[1] - new[0]).cross(new[2] - new[0]);
                    n_new.dot(n_old) > 0.0
                        && n_new.normalize_or_zero().dot(around) >= std::f32::consts::FRAC_1_SQRT_2
                        && quality(new[0], new[1], new[2]) >= min_quality
                        && (0..3).all(|k| new[k].distance_squared(new[(k + 1) % 3]) <= max_edge2)
                });
                if ok {
                    done = Some(u);
                    break;
                }
            }
            let Some(u) = done else {
                settled[v] = fraction >= 1.0 && !waiting;
                continue;
            };
            // Collapse v into u: drop the two triangles on the edge first (so u's fan never
            // overflows), then hand v's other triangles to u.
            for k in 0..len_v {
                let t = fan[v * FAN + k] as usize;
                if tris[t].contains(&(u as u32)) {
                    tri_alive[t] = false;
                    for x in tris[t] {
                        let x = x as usize;
                        if x != v {
                            let len = fan_len[x] as usize;
                            let list = &mut fan[x * FAN..x * FAN + len];
                            if let Some(i) = list.iter().position(|&y| y as usize == t) {
                                list[i] = list[len - 1];
                                fan_len[x] -= 1;
                            }
                        }
                    }
                }
            }
            for k in 0..len_v {
                let t = fan[v * FAN + k] as usize;
                if tri_alive[t] {
                    for x in tris[t].iter_mut() {
                        if *x as usize == v {
                            *x = u as u32;
                        }
                    }
                    let len = fan_len[u] as usize;
                    fan[u * FAN + len] = t as u32;
                    fan_len[u] += 1;
                }
            }
            fan_len[v] = 0;
            let qv = q[v];
            add(&mut q[u], &qv);
            w[u] += w[v];
            own[u] = eval(&q[u], pos_d[u]);
            alive[v] = false;
            removed.push(global[v]);
            touched[u] = true;
            dirty[u] = true;
            settled[u] = false;
            for &x in &nv[..len_v] {
                dirty[x as usize] = true;
                settled[x as usize] = false;
            }
            collapses += 1;
        }
        if collapses == 0 && pass >= 2 {
            break;
        }
    }
    let out_tris = tris
        .iter()
        .zip(&tri_alive)
        .filter(|(_, a)| **a)
        .map(|(t, _)| t.map(|v| global[v as usize]))
        .collect();
    // The first pass hands back every free survivor's quadric: no one else has it.
    let all_free = ctx.quadrics.is_none();
    let merged = (0..n)
        .filter(|&v| alive[v] && (touched[v] || (all_free && v >= n_frozen)))
        .map(|v| (global[v], q[v], w[v]))
        .collect();
    RegionOut {
        tris: out_tris,
        removed,
        merged,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// A closed UV sphere of `radius_mm`: `rings` latitude bands, `sectors` around.
    fn sphere(radius_mm: f32, rings: u32, sectors: u32) -> (Vec<Vec3>, Vec<[u32; 3]>) {
        let mut positions = vec![Vec3::new(0.0, 0.0, radius_mm)];
        for i in 1..rings {
            let theta = std::f32::consts::PI * i as f32 / rings as f32;
            for j in 0..sectors {
                let phi = std::f32::consts::TAU * j as f32 / sectors as f32;
                positions.push(
                    radius_mm
                        * Vec3::new(
                            theta.sin() * phi.cos(),
                            theta.sin() * phi.sin(),
                            theta.cos(),
                        ),
                );
            }
        }
        positions.push(Vec3::new(0.0, 0.0, -radius_mm));
        let south = positions.len() as u32 - 1;
        let at = |i: u32, j: u32| 1 + (i - 1) * sectors + j % sectors;
        let mut tris = Vec::new();
        for j in 0..sectors {
            tris.push([0, at(1, j), at(1, j + 1)]);
            tris.push([south, at(rings - 1, j + 1), at(rings - 1, j)]);
        }
        for i in 1..rings - 1 {
            for j in 0..sectors {
                tris.push([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
                tris.push([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
            }
        }
        (positions, tris)
    }

    #[test]
    fn region_and_seam_quadrics_equal_one_sum_over_all_triangles_bit_for_bit() {
        let (positions, tris) = sphere(10.0, 40, 60);
        let pos_d: Vec<DVec3> = positions.iter().map(|p| p.as_dvec3()).collect();
        let (reference_q, reference_w) = local_quadrics(&tris, &pos_d);
        let (regions, shared) = region_groups(&positions, &tris, 3.0, 0.0);
        assert!(regions.len() > 20, "{} regions", regions.len());
        let mut q = vec![[0.0f64; 10]; positions.len()];
        let mut w = vec![0.0f64; positions.len()];
        add_seam_quadrics(&positions, &tris, &shared, &mut q, &mut w);
        let mut seen = vec![false; positions.len()];
        for region in &regions {
            // The region's own numbering, as `simplify_region` makes it.
            let mut global: Vec<u32> = Vec::new();
            let mut local = std::collections::BTreeMap::new();
            let local_tris: Vec<[u32; 3]> = region
                .tris
                .iter()
                .map(|&t| {
                    tris[t as usize].map(|g| {
                        *local.entry(g).or_insert_with(|| {
                            global.push(g);
                            global.len() as u32 - 1
                        })
                    })
                })
                .collect();
            let local_pos: Vec<DVec3> = global.iter().map(|&g| pos_d[g as usize]).collect();
            let (lq, lw) = local_quadrics(&local_tris, &local_pos);
            for (l, &g) in global.iter().enumerate() {
                if !shared[g as usize] {
                    assert!(!seen[g as usize], "vertex {g} is free in two regions");
                    seen[g as usize] = true;
                    q[g as usize] = lq[l];
                    w[g as usize] = lw[l];
                }
            }
        }
        for v in 0..positions.len() {
            assert!(seen[v] || shared[v], "vertex {v} in no region");
            let bits = |x: &[f64]| x.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&q[v]), bits(&reference_q[v]), "quadric of vertex {v}");
            assert_eq!(
                w[v].to_bits(),
                reference_w[v].to_bits(),
                "weight of vertex {v}"
            );
        }
    }

    #[test]
    fn regions_list_every_triangle_once_in_key_then_index_order() {
        let (positions, tris) = sphere(10.0, 30, 45);
        for shift in [0.0, 0.5] {
            let (regions, shared) = region_groups(&positions, &tris, 2.5, shift);
            let key = |t: u32| {
                let [a, b, c] = tris[t as usize].map(|i| positions[i as usize]);
                let r = ((a + b + c) / 3.0 / 2.5 + Vec3::splat(shift)).floor();
                (r.x as i32, r.y as i32, r.z as i32)
            };
            let mut all: Vec<u32> = regions
                .iter()
                .flat_map(|r| r.tris.iter().copied())
                .collect();
            let mut expected: Vec<u32> = (0..tris.len() as u32).collect();
            expected.sort_by_key(|&t| (key(t), t));
            assert_eq!(all, expected);
            all.sort_unstable();
            all.dedup();
            assert_eq!(all.len(), tris.len());
            for region in &regions {
                let k = key(region.tris[0]);
                assert!(region.tris.iter().all(|&t| key(t) == k));
                for &v in &region.frozen_global {
                    assert!(shared[v as usize]);
                }
            }
            // A vertex is shared exactly when its triangles lie in more than one region.
            let mut first_key = vec![None; positions.len()];
            let mut multi = vec![false; positions.len()];
            for t in 0..tris.len() as u32 {
                for &v in &tris[t as usize] {
                    match first_key[v as usize] {
                        None => first_key[v as usize] = Some(key(t)),
                        Some(k) if k != key(t) => multi[v as usize] = true,
                        _ => {}
                    }
                }
            }
            assert_eq!(shared, multi);
        }
    }

    #[test]
    fn the_counting_sort_equals_the_comparison_sort() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for (n, key_count) in [(0usize, 1u64), (1, 1), (1_000, 10), (5_000, 70_000), (3, 9)] {
            let keys: Vec<u64> = (0..n).map(|_| rng.random_range(0..key_count)).collect();
            let counted = sort_by_key(&keys, key_count);
            // A key range far above the list's length takes the comparison sort.
            let compared = sort_by_key(&keys, u64::MAX / 2);
            let mut expected: Vec<u32> = (0..n as u32).collect();
            expected.sort_by_key(|&i| (keys[i as usize], i));
            assert_eq!(counted, expected);
            assert_eq!(compared, expected);
        }
    }
}
