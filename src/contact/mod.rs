//! Capsule–capsule and capsule–wall repulsion (docs/design.md §3; the paper's §2.2.4, after Aouane
//! et al. 2021): nodes i, j of different capsules closer than δ0 repel with
//!
//! ```text
//! φ_ij = ε̄ [(1/d_ij)² − (1/δ0)²] d̂_ij,   d_ij = |x_i − x_j| < δ0,   ε̄ = (100/3) k_S,
//! ```
//!
//! (lattice units, Δx = 1), and the same law acts between a node and a wall at distance d.
//! Pairs are found with a cell list (linear in the number of nodes), never all pairs. The force
//! on each node is summed by that node alone, over its neighbours in a fixed order, so the
//! result is the same for any thread count, and φ_ji = −φ_ij holds exactly (the minimum-image
//! difference is negated exactly).

// Loops over the three axes read best with an index.
#![allow(clippy::needless_range_loop)]

pub mod overlap;

use rayon::prelude::*;

/// Contact law parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactParams {
    /// Interaction range δ0.
    pub range: f64,
    /// Strength ε̄ (force units).
    pub strength: f64,
}

/// The paper's interaction range δ0 (Δx).
pub const PAPER_RANGE: f64 = 1.0;
/// The paper's strength ε̄ in units of k_S (after Aouane et al. 2021).
pub const PAPER_STRENGTH_PER_KS: f64 = 100.0 / 3.0;

impl ContactParams {
    /// The paper's choice: δ0 = 1 Δx, ε̄ = (100/3) k_S.
    pub fn paper(k_s: f64) -> Self {
        Self {
            range: PAPER_RANGE,
            strength: PAPER_STRENGTH_PER_KS * k_s,
        }
    }

    /// Magnitude of the repulsion at distance d (0 at and beyond δ0).
    #[inline]
    pub fn magnitude(&self, d: f64) -> f64 {
        if d >= self.range {
            0.0
        } else {
            self.strength * (1.0 / (d * d) - 1.0 / (self.range * self.range))
        }
    }
}

/// The box the nodes live in.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactBox {
    /// Box lengths (Nx, Ny, Nz).
    pub length: [f64; 3],
    /// Periodic directions (x and y always; z for a box without walls).
    pub periodic: [bool; 3],
    /// Wall planes in z (−½ and Nz − ½), if any.
    pub walls: Option<(f64, f64)>,
}

/// What a contact pass found.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ContactStats {
    /// Interacting node pairs (each counted once).
    pub pairs: usize,
    /// Smallest distance between interacting nodes (closer than δ0; ∞ if none).
    pub min_gap: f64,
    /// Nodes interacting with a wall.
    pub wall_nodes: usize,
}

/// Minimum-image difference a − b.
#[inline]
fn diff(a: &[f64; 3], b: &[f64; 3], bx: &ContactBox) -> [f64; 3] {
    let mut d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    for k in 0..3 {
        if bx.periodic[k] {
            d[k] -= bx.length[k] * (d[k] / bx.length[k]).round();
        }
    }
    d
}

/// Where the members of a periodic axis k leave a gap wider than 2·`reach` (in 64 bins of the
/// wrapped coordinate at most, each at least `reach` long): the (origin, length) of the
/// occupied span beyond the widest gap, or `None` when there is no such gap (the members of
/// one rank of a distributed run fill a band of the box; a serial run's fill all of it). No
/// pair closer than `reach` crosses such a gap, so the cells need not wrap there.
fn open_gap(
    pos: &[[f64; 3]],
    members: &[usize],
    length: f64,
    k: usize,
    reach: f64,
) -> Option<(f64, f64)> {
    let bins = ((length / reach).floor() as usize).clamp(1, 64);
    let w = length / bins as f64;
    let mut used = vec![false; bins];
    for &i in members {
        let b = (pos[i][k].rem_euclid(length) / w).floor() as usize;
        used[b.min(bins - 1)] = true;
    }
    // The longest circular run of empty bins.
    let first = used.iter().position(|&u| u)?;
    let (mut best, mut best_end, mut run) = (0, 0, 0);
    for s in 1..=bins {
        let b = (first + s) % bins;
        if used[b] {
            if run > best {
                (best, best_end) = (run, b);
            }
            run = 0;
        } else {
            run += 1;
        }
    }
    if (best as f64) * w <= 2.0 * reach {
        return None;
    }
    Some((best_end as f64 * w, length - best as f64 * w))
}

/// A cell list over some of the nodes: their indices sorted by cell (counting sort, stable, so
/// the order within a cell is the node order), each entry with its cell.
struct CellList {
    n: [usize; 3],
    /// Whether the cells wrap around each axis (a periodic axis whose members leave a gap
    /// wider than the reach is cut open there, so that its cells cover the members only).
    wrap: [bool; 3],
    start: Vec<usize>,
    /// Node indices in cell order.
    nodes: Vec<usize>,
    /// The cell of each entry of `nodes`.
    cell_of: Vec<usize>,
}

impl CellList {
    /// The cell list of the nodes `members` (ascending node indices) of `pos`.
    fn new(pos: &[[f64; 3]], members: &[usize], bx: &ContactBox, range: f64) -> Self {
        if members.is_empty() {
            return Self {
                n: [1; 3],
                wrap: [false; 3],
                start: vec![0, 0],
                nodes: Vec::new(),
                cell_of: Vec::new(),
            };
        }
        let mut n = [1usize; 3];
        let mut len = [0.0; 3];
        let mut origin = [0.0; 3];
        let mut wrap = bx.periodic;
        for k in 0..3 {
            (origin[k], len[k]) = if bx.periodic[k] {
                match open_gap(pos, members, bx.length[k], k, range) {
                    Some(span) => {
                        wrap[k] = false;
                        span
                    }
                    None => (0.0, bx.length[k]),
                }
            } else {
                let lo = members
                    .iter()
                    .map(|&i| pos[i][k])
                    .fold(f64::INFINITY, f64::min);
                let hi = members
                    .iter()
                    .map(|&i| pos[i][k])
                    .fold(f64::NEG_INFINITY, f64::max);
                (lo, (hi - lo).max(range))
            };
            // Cells of at least δ0: the 27 neighbouring cells hold every partner.
            n[k] = ((len[k] / range).floor() as usize).max(1);
        }
        // No more cells than members (cells only grow, so partners stay within the 27): a
        // sparse set of candidates in a big box needs no array of millions of empty cells.
        while n.iter().product::<usize>() > members.len().max(27) {
            for nk in n.iter_mut() {
                *nk = (*nk * 4 / 5).max(1);
            }
        }
        let size: [f64; 3] = std::array::from_fn(|k| len[k] / n[k] as f64);
        let cell = |p: &[f64; 3]| -> usize {
            let mut c = [0usize; 3];
            for k in 0..3 {
                let u = if bx.periodic[k] && !wrap[k] {
                    (p[k] - origin[k]).rem_euclid(bx.length[k])
                } else {
                    p[k] - origin[k]
                };
                let mut t = (u / size[k]).floor() as i64;
                if wrap[k] {
                    t = t.rem_euclid(n[k] as i64);
                }
                c[k] = t.clamp(0, n[k] as i64 - 1) as usize;
            }
            c[0] + n[0] * (c[1] + n[1] * c[2])
        };
        let member_cell: Vec<usize> = members.iter().map(|&i| cell(&pos[i])).collect();
        let total = n[0] * n[1] * n[2];
        let mut start = vec![0usize; total + 1];
        for &c in &member_cell {
            start[c + 1] += 1;
        }
        for c in 0..total {
            start[c + 1] += start[c];
        }
        let mut fill = start.clone();
        let mut nodes = vec![0usize; members.len()];
        let mut cell_of = vec![0usize; members.len()];
        for (&i, &c) in members.iter().zip(&member_cell) {
            nodes[fill[c]] = i;
            cell_of[fill[c]] = c;
            fill[c] += 1;
        }
        Self {
            n,
            wrap,
            start,
            nodes,
            cell_of,
        }
    }

    /// The distinct cells around cell `c` (itself included), in a fixed order.
    fn neighbours(&self, c: usize, out: &mut Vec<usize>) {
        out.clear();
        let n = self.n;
        let cc = [c % n[0], (c / n[0]) % n[1], c / (n[0] * n[1])];
        for dz in -1i64..=1 {
            for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    let mut t = [0usize; 3];
                    let mut ok = true;
                    for (k, dk) in [dx, dy, dz].into_iter().enumerate() {
                        let v = cc[k] as i64 + dk;
                        if self.wrap[k] {
                            t[k] = v.rem_euclid(n[k] as i64) as usize;
                        } else if v < 0 || v >= n[k] as i64 {
                            ok = false;
                        } else {
                            t[k] = v as usize;
                        }
                    }
                    if ok {
                        out.push(t[0] + n[0] * (t[1] + n[1] * t[2]));
                    }
                }
            }
        }
        out.sort_unstable();
        out.dedup();
    }

    /// The partners of entry `e` (node `nodes[e]`): the nodes of other capsules in the cells
    /// around its own closer than √`reach2`, as (node, minimum-image difference x_i − x_j,
    /// squared distance), in ascending node order (so that the sums over them have the same
    /// order whatever the cells and the thread count). `last` and `nb` cache the neighbour
    /// cells of the previous entry (entries in cell order share them).
    #[allow(clippy::too_many_arguments)]
    fn partners(
        &self,
        e: usize,
        pos: &[[f64; 3]],
        owner: &[u32],
        bx: &ContactBox,
        reach2: f64,
        last: &mut usize,
        nb: &mut Vec<usize>,
        out: &mut Vec<(usize, [f64; 3], f64)>,
    ) {
        let i = self.nodes[e];
        let xi = &pos[i];
        let c = self.cell_of[e];
        if c != *last {
            self.neighbours(c, nb);
            *last = c;
        }
        out.clear();
        for &c in nb.iter() {
            for &j in &self.nodes[self.start[c]..self.start[c + 1]] {
                if owner[j] == owner[i] {
                    continue;
                }
                let d = diff(xi, &pos[j], bx);
                let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                if r2 < reach2 {
                    out.push((j, d, r2));
                }
            }
        }
        out.sort_unstable_by_key(|q| q.0);
    }
}

/// Capsule-level broad phase: the nodes (ascending) that lie within `reach` of both the
/// bounding box and the bounding sphere (about the box centre) of another capsule, minimum
/// image. Every pair of nodes of different capsules closer than `reach` is among them, since
/// each node of such a pair lies inside its own capsule's box and sphere and so within `reach`
/// of its partner's. In a suspension most nodes face no other capsule closely, so the cell
/// list and its searches shrink to the few that do (the sphere excludes what the box of a
/// diagonal neighbour would let in).
fn candidates(pos: &[[f64; 3]], owner: &[u32], bx: &ContactBox, reach: f64) -> Vec<usize> {
    candidates_in_blocks(pos, owner, bx, reach, BLOCK)
}

/// Nodes per block of the broad phase ([`candidates_in_blocks`]).
const BLOCK: usize = 16;

/// [`candidates`], testing blocks of up to `block` consecutive nodes of one capsule first: the
/// same nodes for any block size.
fn candidates_in_blocks(
    pos: &[[f64; 3]],
    owner: &[u32],
    bx: &ContactBox,
    reach: f64,
    block: usize,
) -> Vec<usize> {
    let count = owner.iter().map(|&o| o as usize + 1).max().unwrap_or(0);
    // Blocks of up to `block` consecutive nodes of one capsule (a capsule's nodes are
    // contiguous in every caller, but any order works), each with its bounding box, found in
    // parallel: mesh nodes are numbered row by row of each icosahedron face, so a block is a
    // strip a few Δx long, and one box test stands for the node tests of a whole block that
    // faces no other capsule.
    let mut runs = Vec::new();
    let mut s = 0;
    for i in 1..=owner.len() {
        if i == owner.len() || owner[i] != owner[s] || i - s == block {
            runs.push(s..i);
            s = i;
        }
    }
    let bounds: Vec<([f64; 3], [f64; 3])> = runs
        .par_iter()
        .with_min_len(64)
        .map(|r| {
            let mut b = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
            for p in &pos[r.clone()] {
                for k in 0..3 {
                    b.0[k] = b.0[k].min(p[k]);
                    b.1[k] = b.1[k].max(p[k]);
                }
            }
            b
        })
        .collect();
    let mut lo = vec![[f64::INFINITY; 3]; count];
    let mut hi = vec![[f64::NEG_INFINITY; 3]; count];
    for (r, b) in runs.iter().zip(&bounds) {
        let o = owner[r.start] as usize;
        for k in 0..3 {
            lo[o][k] = lo[o][k].min(b.0[k]);
            hi[o][k] = hi[o][k].max(b.1[k]);
        }
    }
    let centre: Vec<[f64; 3]> = (0..count)
        .map(|c| std::array::from_fn(|k| 0.5 * (lo[c][k] + hi[c][k])))
        .collect();
    let half: Vec<[f64; 3]> = (0..count)
        .map(|c| std::array::from_fn(|k| 0.5 * (hi[c][k] - lo[c][k])))
        .collect();
    let run_radius2: Vec<f64> = runs
        .par_iter()
        .with_min_len(64)
        .map(|r| {
            let c = &centre[owner[r.start] as usize];
            pos[r.clone()]
                .iter()
                .map(|p| (p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2))
                .fold(0.0, f64::max)
        })
        .collect();
    let mut radius2 = vec![0.0f64; count];
    for (r, r2) in runs.iter().zip(&run_radius2) {
        let o = owner[r.start] as usize;
        radius2[o] = radius2[o].max(*r2);
    }
    let radius: Vec<f64> = radius2.iter().map(|r2| r2.sqrt()).collect();
    let reach2: Vec<f64> = radius.iter().map(|r| (r + reach).powi(2)).collect();
    // Capsules whose boxes, grown by `reach`, overlap (O(N²) box tests: 10⁵ for 400 capsules),
    // each with the periodic image of the other that its nodes can meet: when two boxes and
    // the reach span less than half the box along a periodic axis, the image nearest the
    // capsule's centre is the only one any of its nodes can come within reach of, and the
    // minimum image of a node's difference is that one (the same multiple of the box length,
    // so the same bits as [`diff`]).
    let image = |a: usize, b: usize| -> Option<[f64; 3]> {
        let mut m = [0.0; 3];
        for k in 0..3 {
            if bx.periodic[k] {
                if half[a][k] + half[b][k] + reach >= 0.5 * bx.length[k] * (1.0 - 1e-9) {
                    return None;
                }
                m[k] = ((centre[a][k] - centre[b][k]) / bx.length[k]).round();
            }
        }
        Some(m)
    };
    let mut near: Vec<Vec<(usize, Option<[f64; 3]>)>> = vec![Vec::new(); count];
    for a in 0..count {
        if lo[a][0] > hi[a][0] {
            continue; // no nodes
        }
        for b in a + 1..count {
            let d = diff(&centre[b], &centre[a], bx);
            // Boxes grown by the reach overlap, and so do the spheres (which hold the nodes).
            let spheres = radius[a] + radius[b] + reach;
            if (0..3).all(|k| d[k].abs() <= half[a][k] + half[b][k] + reach)
                && d[0] * d[0] + d[1] * d[1] + d[2] * d[2] <= spheres * spheres
            {
                near[a].push((b, image(a, b)));
                near[b].push((a, image(b, a)));
            }
        }
    }
    // A node is a candidate if it lies within `reach` of the box and the sphere of a near
    // capsule; a block is tested node by node only if its box does (which every such node's
    // block does).
    let shifted = |p: &[f64; 3], b: usize, m: &[f64; 3]| -> [f64; 3] {
        let c = &centre[b];
        let mut d = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
        for k in 0..3 {
            if bx.periodic[k] {
                d[k] -= bx.length[k] * m[k];
            }
        }
        d
    };
    let node_near = |i: usize, b: usize, m: &Option<[f64; 3]>| -> bool {
        let d = match m {
            Some(m) => shifted(&pos[i], b, m),
            None => diff(&pos[i], &centre[b], bx),
        };
        (0..3).all(|k| d[k].abs() <= half[b][k] + reach)
            && d[0] * d[0] + d[1] * d[1] + d[2] * d[2] <= reach2[b]
    };
    let block_near = |(blo, bhi): &([f64; 3], [f64; 3]), b: usize, m: &Option<[f64; 3]>| -> bool {
        let Some(m) = m else { return true };
        // The block's box relative to b's centre, and its distance from it.
        let (l, h) = (shifted(blo, b, m), shifted(bhi, b, m));
        let mut dist2 = 0.0;
        for k in 0..3 {
            let g = if l[k] > 0.0 {
                l[k]
            } else if h[k] < 0.0 {
                -h[k]
            } else {
                0.0
            };
            if g > half[b][k] + reach {
                return false;
            }
            dist2 += g * g;
        }
        // A margin for the rounding of the box corners against the nodes' own differences.
        dist2 <= reach2[b] * (1.0 + 1e-12) + 1e-12
    };
    runs.par_iter()
        .zip(bounds.par_iter())
        .with_min_len(16)
        .flat_map_iter(|(r, bounds)| {
            // The near capsules this block comes within reach of; its nodes are tested
            // against those only.
            let facing: Vec<&(usize, Option<[f64; 3]>)> = near[owner[r.start] as usize]
                .iter()
                .filter(|(b, m)| block_near(bounds, *b, m))
                .collect();
            let r = if facing.is_empty() { 0..0 } else { r.clone() };
            r.filter(move |&i| facing.iter().any(|(b, m)| node_near(i, *b, m)))
        })
        .collect()
}

/// Contact forces on every node (overwrites `out`): node–node repulsion between different
/// capsules (`owner[i]` is the capsule of node i) and node–wall repulsion.
pub fn contact_forces(
    pos: &[[f64; 3]],
    owner: &[u32],
    bx: &ContactBox,
    p: &ContactParams,
    out: &mut [[f64; 3]],
) -> ContactStats {
    contact_forces_counted(pos, owner, bx, p, out, |_| true).finish()
}

/// The share of a [`ContactStats`] of some of the nodes: pairs counted from each counted node
/// (so every pair twice over all nodes), the smallest in-range distance and the wall nodes
/// among them. Shares of disjoint node sets combine with [`PartialContactStats::combine`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PartialContactStats {
    pub pair_ends: usize,
    pub min_gap: f64,
    pub wall_nodes: usize,
}

impl Default for PartialContactStats {
    fn default() -> Self {
        Self {
            pair_ends: 0,
            min_gap: f64::INFINITY,
            wall_nodes: 0,
        }
    }
}

impl PartialContactStats {
    /// The share of the union of two disjoint node sets.
    pub fn combine(self, o: Self) -> Self {
        Self {
            pair_ends: self.pair_ends + o.pair_ends,
            min_gap: self.min_gap.min(o.min_gap),
            wall_nodes: self.wall_nodes + o.wall_nodes,
        }
    }
    /// The statistics of all nodes, once every node has been counted in exactly one share.
    pub fn finish(self) -> ContactStats {
        ContactStats {
            pairs: self.pair_ends / 2,
            min_gap: self.min_gap,
            wall_nodes: self.wall_nodes,
        }
    }
}

/// [`contact_forces`], with the statistics of the nodes for which `counted(i)` holds only.
///
/// The force on node i is the sum over its partners within δ0 in ascending node order, so it
/// depends only on the positions of i and of its partners, not on which other nodes are given:
/// a rank of a distributed run that holds a node together with all nodes within δ0 of it
/// computes the node's force bitwise as a serial run does (as long as node order is the
/// global order).
pub fn contact_forces_counted(
    pos: &[[f64; 3]],
    owner: &[u32],
    bx: &ContactBox,
    p: &ContactParams,
    out: &mut [[f64; 3]],
    counted: impl Fn(usize) -> bool + Sync,
) -> PartialContactStats {
    assert_eq!(pos.len(), owner.len());
    assert_eq!(pos.len(), out.len());
    // One capsule: no pairs, only the walls.
    let single = owner.iter().all(|&o| o == owner[0]);
    let members = if single {
        Vec::new()
    } else {
        candidates(pos, owner, bx, p.range)
    };
    let cells = CellList::new(pos, &members, bx, p.range);
    // Candidates in cell order, so consecutive ones share their neighbour-cell list. Each
    // node's partners are sorted by node index before they are summed, so the sum has the same
    // order whatever the cells and the thread count.
    let range2 = p.range * p.range;
    let per_entry: Vec<([f64; 3], usize, f64)> = (0..cells.nodes.len())
        .into_par_iter()
        .map_init(
            || (usize::MAX, Vec::new(), Vec::new()),
            |(last, nb, partners), e| {
                cells.partners(e, pos, owner, bx, range2, last, nb, partners);
                let mut acc = [0.0; 3];
                let mut gap2 = f64::INFINITY;
                for &(_, d, r2) in partners.iter() {
                    gap2 = gap2.min(r2);
                    add_pair(&mut acc, &d, r2, p);
                }
                (acc, partners.len(), gap2)
            },
        )
        .collect();
    out.fill([0.0; 3]);
    let mut s = PartialContactStats::default();
    for (&i, r) in cells.nodes.iter().zip(&per_entry) {
        out[i] = r.0;
        if counted(i) {
            s.pair_ends += r.1;
            s.min_gap = s.min_gap.min(r.2);
        }
    }
    s.min_gap = s.min_gap.sqrt();
    s.wall_nodes = wall_forces(pos, bx, p, out, counted);
    s
}

/// Adds the node–wall repulsion to `out`; returns the number of counted nodes it acts on.
fn wall_forces(
    pos: &[[f64; 3]],
    bx: &ContactBox,
    p: &ContactParams,
    out: &mut [[f64; 3]],
    counted: impl Fn(usize) -> bool + Sync,
) -> usize {
    let Some(walls) = bx.walls else {
        return 0;
    };
    out.par_iter_mut()
        .zip(pos.par_iter())
        .enumerate()
        .map(|(i, (f, x))| {
            let (w, acts) = wall_term(x[2], walls, p);
            f[2] += w;
            (counted(i) && acts) as usize
        })
        .sum()
}

/// The z force of both walls at height `z` (the lower one's push up minus the upper one's
/// push down) and whether either acts.
#[inline]
fn wall_term(z: f64, (lo, hi): (f64, f64), p: &ContactParams) -> (f64, bool) {
    let (ml, mh) = (
        p.magnitude((z - lo).max(1e-12)),
        p.magnitude((hi - z).max(1e-12)),
    );
    (ml - mh, ml != 0.0 || mh != 0.0)
}

/// Adds the repulsion of a partner at difference `d` (x_i − x_j, squared length `r2` < δ0²)
/// to `acc`: the one expression both contact paths sum, so that they agree bitwise.
#[inline]
fn add_pair(acc: &mut [f64; 3], d: &[f64; 3], r2: f64, p: &ContactParams) {
    let r = r2.sqrt();
    let m = p.magnitude(r);
    for k in 0..3 {
        acc[k] += m * d[k] / r;
    }
}

/// The skin of the serial runs' [`ContactList`] (Δx): the list holds the pairs within
/// δ0 + skin and is rebuilt when a node has moved half the skin since the last build. With
/// the paper's δ0 = 1 Δx a skin of ½ Δx keeps the list about (1.5)³ ≈ 3.4 times the pairs in
/// range, and a node moving at the wall speed of a 128³ run (about 0.01 Δx per step) lets it
/// stand for about 25 steps. The skin changes no result, only how often the list is built.
pub const LIST_SKIN: f64 = 0.5;

/// A Verlet neighbour list for the contact forces (Verlet 1967; Allen & Tildesley, *Computer
/// Simulation of Liquids*, §5.3): the pairs of nodes of different capsules closer than
/// δ0 + skin, found with the broad phase and cell list of [`contact_forces`], kept until some
/// node has moved more than half the skin from where it was at the build. Until then every
/// pair closer than δ0 is in the list (two nodes approach each other by at most twice the
/// largest displacement), so [`ContactList::forces`] sums, for each node, the terms of its
/// partners closer than δ0 in ascending node order from the same minimum-image differences:
/// bitwise the forces and statistics of [`contact_forces`], without its search in most
/// steps. A change of the node count, the owners, the box or the range rebuilds the list.
#[derive(Clone, Debug)]
pub struct ContactList {
    skin: f64,
    /// The positions, owners, box and reach (δ0 + skin) of the last build.
    at: Vec<[f64; 3]>,
    owner: Vec<u32>,
    bx: Option<ContactBox>,
    reach: f64,
    /// The nodes with a partner within the reach, in cell order, and the partners of
    /// `nodes[e]`, `partners[start[e]..start[e + 1]]`, in ascending node order.
    nodes: Vec<u32>,
    start: Vec<usize>,
    partners: Vec<u32>,
    /// Builds so far.
    pub builds: u64,
}

impl ContactList {
    /// An empty list with the given skin (Δx; 0 rebuilds it at every step in which a node
    /// moved).
    pub fn new(skin: f64) -> Self {
        assert!(skin >= 0.0 && skin.is_finite(), "skin {skin}");
        Self {
            skin,
            at: Vec::new(),
            owner: Vec::new(),
            bx: None,
            reach: f64::NAN,
            nodes: Vec::new(),
            start: vec![0],
            partners: Vec::new(),
            builds: 0,
        }
    }

    /// Whether the list was built for other nodes, owners, box or range.
    fn other(&self, pos: &[[f64; 3]], owner: &[u32], bx: &ContactBox, reach: f64) -> bool {
        self.bx != Some(*bx)
            || self.reach != reach
            || self.at.len() != pos.len()
            || self.owner != owner
    }

    /// The largest squared displacement a node may have since the build while the list still
    /// holds every pair closer than the range: (½ skin)², less 10⁻⁹ of it for the rounding of
    /// the build's distances.
    fn limit2(&self) -> f64 {
        let lim = 0.5 * self.skin * (1.0 - 1e-9);
        lim * lim
    }

    /// The nodes with a partner within the reach at the last build, and the pairs listed
    /// (each counted from both ends).
    pub fn listed(&self) -> (usize, usize) {
        (self.nodes.len(), self.partners.len())
    }

    fn build(&mut self, pos: &[[f64; 3]], owner: &[u32], bx: &ContactBox, reach: f64) {
        self.builds += 1;
        self.at.clear();
        self.at.extend_from_slice(pos);
        self.owner.clear();
        self.owner.extend_from_slice(owner);
        self.bx = Some(*bx);
        self.reach = reach;
        self.nodes.clear();
        self.start.clear();
        self.start.push(0);
        self.partners.clear();
        if owner.iter().all(|&o| o == owner[0]) {
            return; // one capsule (or none): no pairs
        }
        let members = candidates(pos, owner, bx, reach);
        let cells = CellList::new(pos, &members, bx, reach);
        let reach2 = reach * reach;
        let lists: Vec<(u32, Vec<u32>)> = (0..cells.nodes.len())
            .into_par_iter()
            .map_init(
                || (usize::MAX, Vec::new(), Vec::new()),
                |(last, nb, partners), e| {
                    cells.partners(e, pos, owner, bx, reach2, last, nb, partners);
                    let js = partners.iter().map(|q| q.0 as u32).collect();
                    (cells.nodes[e] as u32, js)
                },
            )
            .filter(|(_, js): &(u32, Vec<u32>)| !js.is_empty())
            .collect();
        for (i, js) in lists {
            self.nodes.push(i);
            self.partners.extend(js);
            self.start.push(self.partners.len());
        }
    }

    /// The contact forces on every node (overwrites `out`), as [`contact_forces`] computes
    /// them (bitwise), from the list, rebuilt first where it is stale.
    pub fn forces(
        &mut self,
        pos: &[[f64; 3]],
        owner: &[u32],
        bx: &ContactBox,
        p: &ContactParams,
        out: &mut [[f64; 3]],
    ) -> ContactStats {
        assert_eq!(pos.len(), owner.len());
        assert_eq!(pos.len(), out.len());
        let reach = p.range + self.skin;
        // One pass over every node: the wall force into `out` (as `contact_forces` leaves it
        // on a node without partners, 0 + the wall term), and whether the node moved too far
        // for the list (a non-finite node counts as moved).
        let wall = |z: f64| bx.walls.map_or((0.0, false), |w| wall_term(z, w, p));
        let other = self.other(pos, owner, bx, reach);
        let (at, lim2) = (&self.at, self.limit2());
        let (wall_nodes, moved) = out
            .par_iter_mut()
            .zip(pos.par_iter())
            .enumerate()
            .with_min_len(4096)
            .map(|(i, (f, x))| {
                let (w, acts) = wall(x[2]);
                *f = [0.0, 0.0, 0.0 + w];
                let moved = !other && {
                    let q = &at[i];
                    let d2 = (x[0] - q[0]).powi(2) + (x[1] - q[1]).powi(2) + (x[2] - q[2]).powi(2);
                    d2 > lim2 || d2.is_nan()
                };
                (acts as usize, moved)
            })
            .reduce(|| (0, false), |a, b| (a.0 + b.0, a.1 || b.1));
        if other || moved {
            self.build(pos, owner, bx, reach);
        }
        let range2 = p.range * p.range;
        let per_entry: Vec<([f64; 3], usize, f64)> = (0..self.nodes.len())
            .into_par_iter()
            .with_min_len(64)
            .map(|e| {
                let xi = &pos[self.nodes[e] as usize];
                let (mut acc, mut n, mut gap2) = ([0.0; 3], 0, f64::INFINITY);
                for &j in &self.partners[self.start[e]..self.start[e + 1]] {
                    let d = diff(xi, &pos[j as usize], bx);
                    let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                    if r2 < range2 {
                        n += 1;
                        gap2 = gap2.min(r2);
                        add_pair(&mut acc, &d, r2, p);
                    }
                }
                (acc, n, gap2)
            })
            .collect();
        let mut s = PartialContactStats::default();
        for (&i, r) in self.nodes.iter().zip(&per_entry) {
            let i = i as usize;
            // the pairs' sum, then the wall term added to it, as `contact_forces` does
            out[i] = r.0;
            if bx.walls.is_some() {
                out[i][2] += wall(pos[i][2]).0;
            }
            s.pair_ends += r.1;
            s.min_gap = s.min_gap.min(r.2);
        }
        s.min_gap = s.min_gap.sqrt();
        s.wall_nodes = wall_nodes;
        s.finish()
    }
}

/// Smallest distance between nodes of different capsules, looked for up to `cutoff` (a cell
/// list of cells ≥ `cutoff` over the broad-phase candidates); ∞ when no two capsules come that
/// close. For the `min_gap` output, at output times.
pub fn min_distance(pos: &[[f64; 3]], owner: &[u32], bx: &ContactBox, cutoff: f64) -> f64 {
    assert_eq!(pos.len(), owner.len());
    if owner.iter().all(|&o| o == owner[0]) {
        return f64::INFINITY;
    }
    let members = candidates(pos, owner, bx, cutoff);
    let cells = CellList::new(pos, &members, bx, cutoff);
    let cut2 = cutoff * cutoff;
    let best = (0..cells.nodes.len())
        .into_par_iter()
        .map_init(
            || (usize::MAX, Vec::new()),
            |(last, nb), e| {
                let i = cells.nodes[e];
                let c = cells.cell_of[e];
                if c != *last {
                    cells.neighbours(c, nb);
                    *last = c;
                }
                let mut best = cut2;
                for &c in nb.iter() {
                    for &j in &cells.nodes[cells.start[c]..cells.start[c + 1]] {
                        if owner[j] != owner[i] {
                            let d = diff(&pos[i], &pos[j], bx);
                            best = best.min(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
                        }
                    }
                }
                best
            },
        )
        .reduce(|| cut2, f64::min);
    if best >= cut2 {
        f64::INFINITY
    } else {
        best.sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A tiny deterministic generator (xorshift) for the random configurations.
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> f64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    fn random_nodes(
        n: usize,
        bx: &ContactBox,
        capsules: u32,
        seed: u64,
    ) -> (Vec<[f64; 3]>, Vec<u32>) {
        let mut r = Rng(seed);
        let pos = (0..n)
            .map(|_| {
                // Unwrapped coordinates: up to one box length outside in periodic directions.
                let mut p = [0.0; 3];
                for k in 0..3 {
                    p[k] = if bx.periodic[k] {
                        (r.next() * 3.0 - 1.0) * bx.length[k]
                    } else {
                        r.next() * (bx.length[k] - 1.0)
                    };
                }
                p
            })
            .collect();
        let owner = (0..n)
            .map(|_| (r.next() * capsules as f64) as u32)
            .collect();
        (pos, owner)
    }

    /// `count` compact "capsules": `per` nodes on a sphere of radius 2.5 each, about random
    /// centres in a box of `length` (some across the periodic boundary in x, clear of the walls
    /// in z), at random points, numbered at random or (`banded`) in latitude bands, so that
    /// consecutive nodes lie close together as on a mesh.
    fn spheres(
        r: &mut Rng,
        count: u32,
        per: usize,
        length: [f64; 3],
        banded: bool,
    ) -> (Vec<[f64; 3]>, Vec<u32>) {
        let (mut pos, mut owner) = (Vec::new(), Vec::new());
        for c in 0..count {
            let centre = [
                r.next() * length[0] - 1.0,
                r.next() * length[1] + 0.5,
                2.5 + r.next() * (length[2] - 5.5),
            ];
            let mut pts: Vec<(f64, f64)> = (0..per)
                .map(|_| (r.next() * 2.0 - 1.0, r.next() * std::f64::consts::TAU))
                .collect();
            if banded {
                pts.sort_by(|a, b| a.partial_cmp(b).unwrap());
            }
            for (u, v) in pts {
                let s = (1.0 - u * u).sqrt();
                pos.push([
                    centre[0] + 2.5 * s * v.cos(),
                    centre[1] + 2.5 * s * v.sin(),
                    centre[2] + 2.5 * u,
                ]);
                owner.push(c);
            }
        }
        (pos, owner)
    }

    fn brute(pos: &[[f64; 3]], owner: &[u32], bx: &ContactBox, p: &ContactParams) -> Vec<[f64; 3]> {
        let mut out = vec![[0.0; 3]; pos.len()];
        for i in 0..pos.len() {
            for j in 0..pos.len() {
                if owner[i] == owner[j] {
                    continue;
                }
                let d = diff(&pos[i], &pos[j], bx);
                let r = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                let m = p.magnitude(r);
                for k in 0..3 {
                    out[i][k] += if m != 0.0 { m * d[k] / r } else { 0.0 };
                }
            }
            if let Some((lo, hi)) = bx.walls {
                out[i][2] += p.magnitude((pos[i][2] - lo).max(1e-12))
                    - p.magnitude((hi - pos[i][2]).max(1e-12));
            }
        }
        out
    }

    /// What a rank of a distributed run relies on: a node's force is the same, bit for bit,
    /// when only part of the nodes is given, as long as every node within δ0 of it is; and the
    /// statistics of disjoint counted shares add up to those of the whole.
    #[test]
    fn a_force_depends_only_on_the_nodes_within_range_and_shares_add_up() {
        let p = ContactParams {
            range: 1.0,
            strength: 0.01,
        };
        let bx = ContactBox {
            length: [8.0, 7.0, 6.0],
            periodic: [true, true, false],
            walls: Some((-0.5, 5.5)),
        };
        let (pos, owner) = random_nodes(600, &bx, 5, 7);
        let mut all = vec![[0.0; 3]; pos.len()];
        let whole = contact_forces(&pos, &owner, &bx, &p, &mut all);
        assert!(whole.pairs > 10 && whole.wall_nodes > 0, "{whole:?}");
        // A y-band of the box as targets, the nodes within 1.5 of it as what a rank is given
        // (in node order), the rest dropped.
        let wrapped = |y: f64| y.rem_euclid(7.0);
        let (lo, hi) = (2.5, 4.0);
        let given: Vec<usize> = (0..pos.len())
            .filter(|&i| (lo - 1.5..hi + 1.5).contains(&wrapped(pos[i][1])))
            .collect();
        assert!(given.len() < pos.len() * 3 / 4);
        let sub_pos: Vec<[f64; 3]> = given.iter().map(|&i| pos[i]).collect();
        let sub_owner: Vec<u32> = given.iter().map(|&i| owner[i]).collect();
        let mut sub = vec![[0.0; 3]; given.len()];
        let target = |k: usize| (lo..hi).contains(&wrapped(sub_pos[k][1]));
        let share = contact_forces_counted(&sub_pos, &sub_owner, &bx, &p, &mut sub, target);
        let mut checked = 0;
        for (k, &i) in given.iter().enumerate() {
            if target(k) {
                assert_eq!(sub[k], all[i], "node {i}");
                checked += 1;
            }
        }
        assert!(checked > 100, "{checked}");
        // Shares: the band and its complement, counted on the whole set, give the whole.
        let band = |i: usize| (lo..hi).contains(&wrapped(pos[i][1]));
        let mut f = vec![[0.0; 3]; pos.len()];
        let a = contact_forces_counted(&pos, &owner, &bx, &p, &mut f, band);
        let b = contact_forces_counted(&pos, &owner, &bx, &p, &mut f, |i| !band(i));
        assert_eq!(a.combine(b).finish(), whole);
        assert_eq!(a, share);
    }

    /// Nodes in a band across the periodic boundary y = 0 (as a rank of a distributed run
    /// holds them): the cells are cut open at the empty part of y and must still find every
    /// pair, those across y = 0 included.
    #[test]
    fn a_band_across_the_periodic_boundary_finds_the_brute_force_pairs() {
        let p = ContactParams {
            range: 1.0,
            strength: 0.01,
        };
        let bx = ContactBox {
            length: [6.0, 16.0, 5.0],
            periodic: [true, true, false],
            walls: Some((-0.5, 4.5)),
        };
        let (mut pos, owner) = random_nodes(500, &bx, 4, 11);
        let mut r = Rng(3);
        for q in pos.iter_mut() {
            // y in [−2, 3), a third of them one box length up (unwrapped coordinates).
            q[1] = -2.0 + 5.0 * r.next() + if r.next() < 0.3 { 16.0 } else { 0.0 };
        }
        let members: Vec<usize> = (0..pos.len()).collect();
        assert_eq!(
            open_gap(&pos, &members, 16.0, 1, 1.0).map(|(o, l)| (o, l <= 6.0)),
            Some((14.0, true))
        );
        let mut f = vec![[0.0; 3]; pos.len()];
        let s = contact_forces(&pos, &owner, &bx, &p, &mut f);
        let b = brute(&pos, &owner, &bx, &p);
        assert!(s.pairs > 50, "too few pairs to test ({})", s.pairs);
        let mut across = 0;
        for (i, (a, e)) in f.iter().zip(&b).enumerate() {
            for k in 0..3 {
                assert!(
                    (a[k] - e[k]).abs() <= 1e-12 * e[k].abs().max(1.0),
                    "node {i}"
                );
            }
            across += (pos[i][1].rem_euclid(16.0) > 15.0 && a[1] != 0.0) as usize;
        }
        assert!(across > 3, "too few pairs across y = 0 ({across})");
    }

    #[test]
    fn cell_list_finds_exactly_the_brute_force_pairs() {
        let p = ContactParams {
            range: 1.0,
            strength: 0.01,
        };
        for (seed, bx) in [
            (
                1,
                ContactBox {
                    length: [8.0, 7.0, 6.0],
                    periodic: [true, true, false],
                    walls: Some((-0.5, 5.5)),
                },
            ),
            (
                2,
                ContactBox {
                    length: [5.0, 9.0, 4.0],
                    periodic: [true, true, true],
                    walls: None,
                },
            ),
            // Fewer than three cells across y: the neighbour cells repeat and must be visited once.
            (
                3,
                ContactBox {
                    length: [6.0, 2.0, 5.0],
                    periodic: [true, true, false],
                    walls: Some((-0.5, 4.5)),
                },
            ),
        ] {
            let (pos, owner) = random_nodes(600, &bx, 5, seed);
            let mut f = vec![[0.0; 3]; pos.len()];
            let s = contact_forces(&pos, &owner, &bx, &p, &mut f);
            let b = brute(&pos, &owner, &bx, &p);
            assert!(
                s.pairs > 10,
                "seed {seed}: too few pairs to test ({})",
                s.pairs
            );
            for (i, (a, e)) in f.iter().zip(&b).enumerate() {
                for k in 0..3 {
                    assert!(
                        (a[k] - e[k]).abs() <= 1e-12 * (1.0 + e[k].abs()),
                        "seed {seed} node {i}: {a:?} vs {e:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn pair_forces_obey_newtons_third_law_and_vanish_beyond_the_range() {
        let p = ContactParams {
            range: 1.0,
            strength: 0.3,
        };
        let bx = ContactBox {
            length: [10.0, 10.0, 10.0],
            periodic: [true, true, true],
            walls: None,
        };
        // Two nodes of different capsules straddling the periodic boundary in x.
        for d in [0.2, 0.5, 0.99, 1.0, 1.3] {
            let pos = vec![[9.8, 3.0, 3.0], [9.8 + d, 3.0, 3.0]];
            let mut f = vec![[0.0; 3]; 2];
            contact_forces(&pos, &[0, 1], &bx, &p, &mut f);
            for k in 0..3 {
                assert_eq!(f[0][k], -f[1][k], "d = {d}");
            }
            let expect = if d < 1.0 {
                0.3 * (1.0 / (d * d) - 1.0)
            } else {
                0.0
            };
            assert!(
                (f[1][0] - expect).abs() < 1e-12 * expect.max(1.0),
                "d = {d}: {} vs {expect}",
                f[1][0]
            );
        }
        // Random many-body configuration: the total is zero to round-off.
        let (pos, owner) = random_nodes(800, &bx, 7, 9);
        let mut f = vec![[0.0; 3]; pos.len()];
        let s = contact_forces(&pos, &owner, &bx, &p, &mut f);
        let scale: f64 = f.iter().map(|v| v[0].abs() + v[1].abs() + v[2].abs()).sum();
        for k in 0..3 {
            let t: f64 = f.iter().map(|v| v[k]).sum();
            assert!(
                t.abs() < 1e-12 * scale,
                "net contact force {t} (scale {scale}, {} pairs)",
                s.pairs
            );
        }
    }

    #[test]
    fn walls_push_nodes_back_into_the_fluid() {
        let p = ContactParams::paper(1e-3);
        let bx = ContactBox {
            length: [8.0, 8.0, 10.0],
            periodic: [true, true, false],
            walls: Some((-0.5, 9.5)),
        };
        let pos = vec![[1.0, 1.0, -0.2], [2.0, 2.0, 9.1], [3.0, 3.0, 5.0]];
        let mut f = vec![[0.0; 3]; 3];
        let s = contact_forces(&pos, &[0, 0, 0], &bx, &p, &mut f);
        assert!(f[0][2] > 0.0 && f[1][2] < 0.0 && f[2][2] == 0.0);
        assert_eq!(s.wall_nodes, 2);
        assert!((f[1][2] + p.magnitude(0.4)).abs() < 1e-15);
    }

    #[test]
    fn contact_forces_do_not_depend_on_the_thread_count() {
        let p = ContactParams {
            range: 1.0,
            strength: 0.05,
        };
        let bx = ContactBox {
            length: [9.0, 8.0, 7.0],
            periodic: [true, true, false],
            walls: Some((-0.5, 6.5)),
        };
        let (pos, owner) = random_nodes(2000, &bx, 9, 4);
        let run = |t: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap();
            let mut f = vec![[0.0; 3]; pos.len()];
            pool.install(|| contact_forces(&pos, &owner, &bx, &p, &mut f));
            f
        };
        let (a, b) = (run(1), run(2));
        assert!(a
            .iter()
            .flatten()
            .zip(b.iter().flatten())
            .all(|(x, y)| x.to_bits() == y.to_bits()));
    }

    /// The neighbour list gives bitwise the forces and statistics of the search at every step
    /// while nodes drift (each by a random step, each capsule by its own velocity, some across
    /// the periodic boundary), with 1 and 3 threads; it is built far fewer times than it is
    /// used, and again when it must be: after a jump larger than the skin, a change of owners
    /// and of the box.
    #[test]
    fn the_neighbour_list_gives_the_searchs_forces_bitwise() {
        let p = ContactParams {
            range: 1.0,
            strength: 0.05,
        };
        let mut bx = ContactBox {
            length: [16.0, 14.0, 12.0],
            periodic: [true, true, false],
            walls: Some((-0.5, 11.5)),
        };
        let mut r = Rng(11);
        let (mut pos, mut owner) = spheres(&mut r, 14, 300, bx.length, true);
        let count = 14;
        let vel: Vec<[f64; 3]> = (0..count)
            .map(|_| std::array::from_fn(|k| if k == 2 { 0.0 } else { 0.02 * (r.next() - 0.5) }))
            .collect();
        let same = |a: &[[f64; 3]], b: &[[f64; 3]]| {
            a.iter()
                .flatten()
                .zip(b.iter().flatten())
                .all(|(x, y)| x.to_bits() == y.to_bits())
        };
        for threads in [1, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let mut list = ContactList::new(LIST_SKIN);
            let (mut a, mut b) = (vec![[0.0; 3]; pos.len()], vec![[0.0; 3]; pos.len()]);
            let mut x = pos.clone();
            let mut pairs = 0;
            for step in 0..120 {
                let (sa, sb) = pool.install(|| {
                    (
                        contact_forces(&x, &owner, &bx, &p, &mut a),
                        list.forces(&x, &owner, &bx, &p, &mut b),
                    )
                });
                assert!(same(&a, &b), "step {step}, {threads} threads");
                assert_eq!(sa.pairs, sb.pairs);
                assert_eq!(sa.min_gap.to_bits(), sb.min_gap.to_bits());
                assert_eq!(sa.wall_nodes, sb.wall_nodes);
                pairs += sa.pairs;
                for (q, &o) in x.iter_mut().zip(&owner) {
                    for k in 0..3 {
                        q[k] += vel[o as usize][k] + 0.004 * (r.next() - 0.5);
                    }
                }
            }
            assert!(pairs > 500, "too few pairs to test: {pairs}");
            // 120 steps of at most 0.012 Δx per step and axis: rebuilt every dozen steps or so
            assert!(
                list.builds >= 3 && list.builds <= 30,
                "{} builds in 120 steps",
                list.builds
            );
            // a jump of one node beyond half the skin rebuilds it
            let builds = list.builds;
            x[7][0] += 0.3;
            list.forces(&x, &owner, &bx, &p, &mut b);
            assert_eq!(list.builds, builds + 1);
            contact_forces(&x, &owner, &bx, &p, &mut a);
            assert!(same(&a, &b));
            // so do new owners (two capsules merged) and a new box
            let mut merged = owner.clone();
            merged.iter_mut().filter(|o| **o == 1).for_each(|o| *o = 0);
            list.forces(&x, &merged, &bx, &p, &mut b);
            assert_eq!(list.builds, builds + 2);
            contact_forces(&x, &merged, &bx, &p, &mut a);
            assert!(same(&a, &b));
            let mut wider = bx;
            wider.length[0] += 1.0;
            list.forces(&x, &owner, &wider, &p, &mut b);
            assert_eq!(list.builds, builds + 3);
        }
        // skin 0: rebuilt whenever anything moved, still the same forces
        let mut list = ContactList::new(0.0);
        let mut a = vec![[0.0; 3]; pos.len()];
        let mut b = a.clone();
        for step in 0..3 {
            contact_forces(&pos, &owner, &bx, &p, &mut a);
            list.forces(&pos, &owner, &bx, &p, &mut b);
            assert!(same(&a, &b));
            assert_eq!(list.builds, step + 1);
            pos.iter_mut().for_each(|q| q[1] += 1e-3);
        }
        // one capsule: walls only
        owner.fill(0);
        bx.walls = Some((0.4, 11.0));
        contact_forces(&pos, &owner, &bx, &p, &mut a);
        let s = list.forces(&pos, &owner, &bx, &p, &mut b);
        assert!(same(&a, &b) && s.pairs == 0 && s.wall_nodes > 0);
    }

    #[test]
    fn min_distance_matches_brute_force() {
        let bx = ContactBox {
            length: [9.0, 8.0, 7.0],
            periodic: [true, true, false],
            walls: Some((-0.5, 6.5)),
        };
        for seed in 1..6 {
            let (pos, owner) = random_nodes(300, &bx, 4, seed);
            let mut brute = f64::INFINITY;
            for i in 0..pos.len() {
                for j in 0..i {
                    if owner[i] != owner[j] {
                        let d = diff(&pos[i], &pos[j], &bx);
                        brute = brute.min((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt());
                    }
                }
            }
            for cutoff in [0.5, 2.0, 3.0] {
                let m = min_distance(&pos, &owner, &bx, cutoff);
                if brute < cutoff {
                    assert_eq!(m, brute, "seed {seed} cutoff {cutoff}");
                } else {
                    assert_eq!(m, f64::INFINITY, "seed {seed} cutoff {cutoff}");
                }
            }
        }
        assert_eq!(
            min_distance(&[[0.0; 3], [0.1; 3]], &[0, 0], &bx, 3.0),
            f64::INFINITY,
            "one capsule has no gap"
        );
    }

    /// Compact "capsules" (nodes on spheres of radius 2.5 about random centres, some across the
    /// periodic boundary, overlapping at random) so that the broad phase really discards nodes
    /// (here 1067 of 1800 are kept): the forces still equal the brute-force sums.
    #[test]
    fn broad_phase_keeps_every_interacting_node() {
        let p = ContactParams {
            range: 1.0,
            strength: 0.01,
        };
        let bx = ContactBox {
            length: [16.0, 15.0, 12.0],
            periodic: [true, true, false],
            walls: Some((-0.5, 11.5)),
        };
        let (pos, owner) = spheres(&mut Rng(11), 12, 150, bx.length, false);
        let mut f = vec![[0.0; 3]; pos.len()];
        let stats = contact_forces(&pos, &owner, &bx, &p, &mut f);
        let b = brute(&pos, &owner, &bx, &p);
        assert!(stats.pairs > 20, "too few pairs to test: {}", stats.pairs);
        for (i, (a, e)) in f.iter().zip(&b).enumerate() {
            for k in 0..3 {
                assert!(
                    (a[k] - e[k]).abs() <= 1e-12 * (1.0 + e[k].abs()),
                    "node {i}"
                );
            }
        }
        let kept = candidates(&pos, &owner, &bx, p.range).len();
        assert!(
            kept < 2 * pos.len() / 3,
            "broad phase kept {kept} of {}",
            pos.len()
        );
    }

    /// The block test of the broad phase is a shortcut only: blocks of any size keep exactly
    /// the nodes that the node-by-node test keeps, here on spheres whose nodes are numbered in
    /// latitude bands (so that blocks are compact and many are discarded whole), some across
    /// the periodic boundary, and in a box too small for the fixed-image shortcut.
    #[test]
    fn blocks_of_any_size_keep_the_nodes_of_the_node_by_node_test() {
        for (length, count) in [([16.0, 15.0, 12.0], 12u32), ([7.0, 6.0, 12.0], 3)] {
            let bx = ContactBox {
                length,
                periodic: [true, true, false],
                walls: Some((-0.5, length[2] - 0.5)),
            };
            let (pos, owner) = spheres(&mut Rng(5), count, 200, length, true);
            let one = candidates_in_blocks(&pos, &owner, &bx, 1.0, 1);
            assert!(
                !one.is_empty() && one.len() < pos.len(),
                "{} of {}",
                one.len(),
                pos.len()
            );
            for block in [2, 7, 16, 64] {
                let got = candidates_in_blocks(&pos, &owner, &bx, 1.0, block);
                assert_eq!(got, one, "box {length:?}, blocks of {block}");
            }
        }
    }
}
