//! Immersed-boundary coupling (docs/design.md §4; the paper's eq. (ibm_force_d)): spreading nodal
//! forces onto the lattice, F(x) = Σ_i φ_i Δ(x_i − x), and interpolating the fluid velocity
//! back, u(x_i) = Σ_x u(x) Δ(x_i − x), with the same kernel.
//!
//! Coordinates: lattice node (i, j, k) sits at (i, j, k); walls at z = −½ and z = Nz − ½.
//! Node coordinates stay unwrapped (a capsule crossing the periodic boundary keeps a continuous
//! shape); only lattice indices wrap in x and y (and in z for a periodic box). No ghost copies:
//! every force is spread exactly once, so Σ_x F = Σ_i φ_i to round-off.

// Stencil loops over the three axes read best with an index.
#![allow(clippy::needless_range_loop)]

pub mod kernel;

use crate::fluid::force::prefetch_cells;
use crate::fluid::ForceField;
pub use kernel::KernelKind;
use kernel::{Delta, Period};
use rayon::prelude::*;

/// Where the lattice ends, for the stencils.
#[derive(Clone, Copy, Debug)]
pub struct Grid {
    pub size: [usize; 3],
    /// Periodic in z too (no walls).
    pub periodic_z: bool,
}

/// A stencil reaching through a wall.
#[derive(Debug, Clone, thiserror::Error)]
#[error(
    "capsule {capsule}, node {node} at z = {z:.3}: the {kernel:?} kernel reaches lattice plane {plane}, beyond the walls \
     (planes 0..{nz}); the membrane has left the fluid — usually the capsule is too close to a wall or the shear too strong"
)]
pub struct WallError {
    pub capsule: usize,
    pub node: usize,
    pub z: f64,
    pub plane: i64,
    pub nz: usize,
    pub kernel: KernelKind,
}

/// The 3D stencil of a point, for the serial reference of the tests.
#[cfg(test)]
#[derive(Clone, Copy, Debug)]
struct Stencil3 {
    sx: kernel::Stencil1,
    sy: kernel::Stencil1,
    sz: kernel::Stencil1,
}

impl Grid {
    /// The plane beyond the walls that the stencil of a point at height z reaches, if any.
    #[inline]
    fn outside(&self, k: KernelKind, z: f64) -> Option<i64> {
        if self.periodic_z {
            return None;
        }
        let (first, width) = k.span(z);
        let last = first + width as i64 - 1;
        if first < 0 {
            Some(first)
        } else if last >= self.size[2] as i64 {
            Some(last)
        } else {
            None
        }
    }

    #[cfg(test)]
    fn stencil(&self, k: KernelKind, p: [f64; 3]) -> Result<Stencil3, i64> {
        if let Some(plane) = self.outside(k, p[2]) {
            return Err(plane);
        }
        Ok(Stencil3 {
            sx: k.stencil(p[0]),
            sy: k.stencil(p[1]),
            sz: k.stencil(p[2]),
        })
    }

    /// Calls `f(cell, weight)` for every lattice cell of the stencil (the serial reference of
    /// the tests).
    #[cfg(test)]
    fn for_each(&self, s: &Stencil3, mut f: impl FnMut(usize, f64)) {
        let [nx, ny, nz] = self.size;
        let axis = |st: &kernel::Stencil1, n: usize| -> Vec<usize> {
            (0..st.width)
                .map(|j| (st.first + j as i64).rem_euclid(n as i64) as usize)
                .collect()
        };
        let (xs, ys, zs) = (axis(&s.sx, nx), axis(&s.sy, ny), axis(&s.sz, nz));
        for c in 0..s.sz.width {
            for b in 0..s.sy.width {
                let wyz = s.sy.weights[b] * s.sz.weights[c];
                let row = nx * (ys[b] + ny * zs[c]);
                for a in 0..s.sx.width {
                    f(row + xs[a], s.sx.weights[a] * wyz);
                }
            }
        }
    }

    /// The periods of the three axes.
    fn periods(&self) -> [Period; 3] {
        self.size.map(Period::new)
    }
}

/// The wrapped first cell of a point's stencil along each axis (what the look-ahead asks the
/// cache for, and where the spreading buckets a node).
#[inline(always)]
fn first_cells<K: Delta<W>, const W: usize>(periods: &[Period; 3], p: &[f64; 3]) -> [usize; 3] {
    std::array::from_fn(|a| periods[a].wrap(K::first(p[a])))
}

/// The wrapped cells and the weights of the stencil of a point, per axis.
struct Stencil<const W: usize> {
    cells: [[usize; W]; 3],
    weights: [[f64; W]; 3],
}

#[inline(always)]
fn stencil<K: Delta<W>, const W: usize>(periods: &[Period; 3], p: &[f64; 3]) -> Stencil<W> {
    let s = [K::stencil(p[0]), K::stencil(p[1]), K::stencil(p[2])];
    Stencil {
        cells: std::array::from_fn(|a| periods[a].run::<W>(s[a].0)),
        weights: s.map(|(_, w)| w),
    }
}

/// Checks that every node's stencil stays between the walls; `capsule_of(node)` names the
/// capsule and its local node index for the message.
pub fn check_inside(
    grid: &Grid,
    k: KernelKind,
    positions: &[[f64; 3]],
    capsule_of: impl Fn(usize) -> (usize, usize),
) -> Result<(), WallError> {
    if grid.periodic_z {
        return Ok(());
    }
    let bad = positions
        .par_iter()
        .with_min_len(4096)
        .position_first(|p| grid.outside(k, p[2]).is_some());
    match bad {
        None => Ok(()),
        Some(n) => {
            let (capsule, node) = capsule_of(n);
            Err(WallError {
                capsule,
                node,
                z: positions[n][2],
                plane: grid.outside(k, positions[n][2]).unwrap_or_default(),
                nz: grid.size[2],
                kernel: k,
            })
        }
    }
}

/// Lattice planes per slab of the parallel spreading, at least: small enough for several
/// slabs per thread, large enough that most stencils fall in one slab. Any slab size gives the
/// same sums (see [`spread_window`]), so the slabs may follow the thread count.
const SLAB_PLANES: usize = 4;

/// Spreads nodal forces onto the force field (added to what it holds), in parallel over slabs
/// of lattice planes: each slab adds the contributions of the nodes whose stencils reach it,
/// to its own cells only. Every cell sums its contributions by the row (plane, then y) where a
/// stencil starts, then in node order, whatever the slabs and the thread count. Nodes must have passed
/// [`check_inside`].
pub fn spread(
    grid: &Grid,
    k: KernelKind,
    positions: &[[f64; 3]],
    forces: &[[f64; 3]],
    field: &mut ForceField,
) {
    spread_with(
        &mut SpreadBuffers::default(),
        grid,
        k,
        positions,
        forces,
        field,
    )
}

/// The node buckets of [`spread`], kept between steps so that a big suspension does not
/// allocate (and page-fault in) megabytes every step.
#[derive(Debug, Default)]
pub struct SpreadBuffers {
    /// The (wrapped) lattice row y + ny z where each node's stencil starts, or SKIP.
    row: Vec<u32>,
    /// Node indices, row after row (in node order within a row): consecutive nodes write to
    /// the same few rows, which stay in the L1 cache.
    order: Vec<u32>,
    start: Vec<usize>,
    fill: Vec<usize>,
    /// The fused spreading's stencils, in `order`: per node the wrapped first x cell, the
    /// weights along x, y and z and the force ([`FusedSpread::prepare`]), 3 W + 4 values.
    stencils: Vec<f64>,
}

/// [`spread`] with buffers kept by the caller.
pub fn spread_with(
    buf: &mut SpreadBuffers,
    grid: &Grid,
    k: KernelKind,
    positions: &[[f64; 3]],
    forces: &[[f64; 3]],
    field: &mut ForceField,
) {
    spread_window(
        buf,
        grid,
        k,
        positions,
        forces,
        field,
        &RowWindow::whole(grid),
    )
}

/// The spread of a step: clears the field (to its uniform part, only where it was written),
/// spreads the nodal forces onto the rows of `window` ([`spread_window`]) and settles the
/// field for the fluid step ([`ForceField::settle`]).
pub fn spread_afresh(
    buf: &mut SpreadBuffers,
    grid: &Grid,
    k: KernelKind,
    positions: &[[f64; 3]],
    forces: &[[f64; 3]],
    field: &mut ForceField,
    window: &RowWindow,
) {
    field.clear_lazily();
    spread_window(buf, grid, k, positions, forces, field, window);
    field.settle();
}

/// The lattice rows y ∈ `rows` of planes z ∈ `planes` that a force field holds, row y of
/// plane z at local row (y − rows.start + `offset`) + `field_ny` (z − planes.start +
/// `plane_offset`): the whole lattice, or the block of one rank of a distributed run
/// ([`crate::parallel`]), whose field has halo rows and planes around the block.
#[derive(Clone, Debug)]
pub struct RowWindow {
    pub rows: std::ops::Range<usize>,
    pub offset: usize,
    pub field_ny: usize,
    pub planes: std::ops::Range<usize>,
    pub plane_offset: usize,
}

impl RowWindow {
    /// The whole lattice of `grid`, without halo.
    pub fn whole(grid: &Grid) -> Self {
        RowWindow {
            rows: 0..grid.size[1],
            offset: 0,
            field_ny: grid.size[1],
            planes: 0..grid.size[2],
            plane_offset: 0,
        }
    }
}

/// [`spread_with`] onto the rows of `window` only (contributions to other rows are skipped).
/// Each cell adds its contributions in the order of the whole-lattice spreading (by the row
/// where a stencil starts, plane by plane, then node order), so a slab holds bitwise what the same rows of a
/// serial field hold, given the nodes in the same order.
pub fn spread_window(
    buf: &mut SpreadBuffers,
    grid: &Grid,
    k: KernelKind,
    positions: &[[f64; 3]],
    forces: &[[f64; 3]],
    field: &mut ForceField,
    window: &RowWindow,
) {
    assert_eq!(positions.len(), forces.len(), "one force per node");
    assert!(
        positions.len() < u32::MAX as usize,
        "more than 2³² − 1 nodes on one rank"
    );
    match k {
        KernelKind::TwoPoint => {
            spread_k::<kernel::TwoPoint, 2>(buf, grid, positions, forces, field, window)
        }
        KernelKind::Peskin3 => {
            spread_k::<kernel::Peskin3, 3>(buf, grid, positions, forces, field, window)
        }
        KernelKind::Peskin4 => {
            spread_k::<kernel::Peskin4, 4>(buf, grid, positions, forces, field, window)
        }
    }
}

/// [`spread_window`] for one kernel.
fn spread_k<K: Delta<W>, const W: usize>(
    buf: &mut SpreadBuffers,
    grid: &Grid,
    positions: &[[f64; 3]],
    forces: &[[f64; 3]],
    field: &mut ForceField,
    window: &RowWindow,
) {
    let [_, ny, nz] = grid.size;
    let periods = grid.periods();
    let (y0, y1, off, fny) = (
        window.rows.start,
        window.rows.end,
        window.offset,
        window.field_ny,
    );
    let (p0, p1, poff) = (window.planes.start, window.planes.end, window.plane_offset);
    // The local field row of row y of plane z (both inside the window).
    let local = move |y: usize, z: usize| (y - y0 + off) + fny * (z - p0 + poff);
    bucket::<K, W>(buf, grid, positions, window);
    let SpreadBuffers { order, start, .. } = buf;
    let (order, start) = (&*order, &*start);
    let planes_per_slab = SLAB_PLANES
        .max(nz / (4 * rayon::current_num_threads()))
        .max(W - 1);
    field.par_slabs(planes_per_slab * fny, |row0, slab| {
        // The slab's local planes, as global planes inside the window (halo planes skipped).
        let (l0, l1) = (row0 / fny, slab.rows().end / fny);
        let (l0, l1) = (l0.max(poff), l1.min(poff + (p1 - p0)));
        if l0 >= l1 {
            return;
        }
        let (z0, z1) = (l0 - poff + p0, l1 - poff + p0);
        // Stencils starting in planes z0 − (W − 1) … z1 − 1 reach the slab, visited in
        // ascending order (each cell sums by start plane); in a periodic box smaller than that
        // range each plane is visited once.
        let lo = z0 as i64 - (W as i64 - 1);
        let planes = (z1 as i64 - lo).min(nz as i64);
        for t in 0..planes {
            let p = lo + t;
            let plane = if grid.periodic_z {
                p.rem_euclid(nz as i64) as usize
            } else if p < 0 {
                continue;
            } else {
                p as usize
            };
            let nodes = &order[start[plane * ny]..start[(plane + 1) * ny]];
            for (j, &n) in nodes.iter().enumerate() {
                if let Some(&m) = nodes.get(j + 2 * LOOKAHEAD) {
                    prefetch_cells(positions, m as usize);
                    prefetch_cells(forces, m as usize);
                }
                if let Some(&m) = nodes.get(j + LOOKAHEAD) {
                    stencil_rows::<K, W>(&periods, &positions[m as usize], |yy, zz, x| {
                        if (z0..z1).contains(&zz) && (y0..y1).contains(&yy) {
                            slab.prefetch(local(yy, zz), x);
                        }
                    });
                }
                let (p, f) = (&positions[n as usize], forces[n as usize]);
                let s = stencil::<K, W>(&periods, p);
                let [xs, ys, zs] = s.cells;
                let [wx, wy, wz] = s.weights;
                for c in 0..W {
                    let z = zs[c];
                    if z < z0 || z >= z1 {
                        continue;
                    }
                    for b in 0..W {
                        let y = ys[b];
                        if y < y0 || y >= y1 {
                            continue;
                        }
                        let wyz = wy[b] * wz[c];
                        let cells = slab.row_mut(local(y, z));
                        for a in 0..W {
                            let w = wx[a] * wyz;
                            let cell = &mut cells[xs[a]];
                            cell[0] += w * f[0];
                            cell[1] += w * f[1];
                            cell[2] += w * f[2];
                        }
                    }
                }
            }
        }
    });
}

/// Nodes whose stencil misses the window's rows are left out (SKIP): a slab of a distributed
/// run buckets only the nodes near it.
const SKIP: u32 = u32::MAX;

/// Sorts the nodes (their indices) by the lattice row y + ny z where their stencil starts, a
/// stable counting sort (node order within a row): `buf.order[buf.start[r]..buf.start[r + 1]]`
/// are the nodes of row r. Nodes whose stencil misses `window` are left out; dropping nodes
/// keeps the order of the others, so each cell still sums in the whole-lattice order.
fn bucket<K: Delta<W>, const W: usize>(
    buf: &mut SpreadBuffers,
    grid: &Grid,
    positions: &[[f64; 3]],
    window: &RowWindow,
) {
    let [_, ny, nz] = grid.size;
    let periods = grid.periods();
    let (y0, y1) = (window.rows.start, window.rows.end);
    let (p0, p1) = (window.planes.start, window.planes.end);
    let whole = y0 == 0 && y1 == ny && p0 == 0 && p1 == nz;
    let SpreadBuffers {
        row,
        order,
        start,
        fill,
        ..
    } = buf;
    positions
        .par_iter()
        .with_min_len(4096)
        .map(|p| {
            assert!(
                grid.outside(K::KIND, p[2]).is_none(),
                "node outside the fluid: call check_inside first"
            );
            let [_, y, z] = first_cells::<K, W>(&periods, p);
            // Rows y … y + W − 1 and planes z … z + W − 1 (wrapped) against the window's.
            let reaches = |first: usize, n: usize, window: &std::ops::Range<usize>| {
                (0..W).any(|b| window.contains(&((first + b) % n)))
            };
            if !(whole || reaches(y, ny, &window.rows) && reaches(z, nz, &window.planes)) {
                return SKIP;
            }
            (y + ny * z) as u32
        })
        .collect_into_vec(row);
    // A counting sort by row, stable: node order within a row.
    let rows = ny * nz;
    start.clear();
    start.resize(rows + 1, 0);
    for &r in row.iter().filter(|&&r| r != SKIP) {
        start[r as usize + 1] += 1;
    }
    for r in 0..rows {
        start[r + 1] += start[r];
    }
    fill.clear();
    fill.extend_from_slice(&start[..rows]);
    order.resize(start[rows], 0);
    for (n, &r) in row.iter().enumerate() {
        if r != SKIP {
            order[fill[r as usize]] = n as u32;
            fill[r as usize] += 1;
        }
    }
}

/// The spreading of a step carried out inside the fluid's sweep instead of before it
/// ([`crate::fluid::Fluid::step_filling`]). [`FusedSpread::prepare`] sorts the nodes by the row
/// where their stencil starts, computes each node's stencil once (first x cell, weights,
/// force: 3 W + 4 values) and marks the rows the stencils reach. Then, as the sweep comes to
/// an active row, [`crate::fluid::RowForces::add_row`] gathers that row's force from the W²
/// buckets whose stencils cover it, and the collision reads it from cache. The force field
/// is written once, row by row, instead of being scattered into by the nodes and read back
/// cold by the fluid step. Each cell adds its contributions in the order of [`spread`] (by
/// start plane, then start row, then node order), so the field and the whole run are
/// bitwise those of the separate spreading (tests here and in `tests/suspension.rs`).
pub struct FusedSpread<'a> {
    grid: Grid,
    kernel: KernelKind,
    stencils: &'a [f64],
    start: &'a [usize],
    order: &'a [u32],
}

impl<'a> FusedSpread<'a> {
    /// Whether the fused spreading gives the separate one's sums on this lattice: not in a
    /// periodic box of fewer than 8 planes, where the separate spreading's one slab visits
    /// the start planes in another order, and not with fewer rows than the widest kernel
    /// (where one stencil covers a row twice).
    pub fn applies(grid: &Grid) -> bool {
        (!grid.periodic_z || grid.size[2] >= 8) && grid.size[1] >= 4
    }

    /// Buckets the nodes (as [`spread`] does), clears `field` and marks the rows their
    /// stencils reach as active ([`ForceField::plan_rows`]), before [`Self::view`]. Nodes must
    /// have passed [`check_inside`], and [`Self::applies`] must hold.
    pub fn prepare(
        buf: &mut SpreadBuffers,
        grid: &Grid,
        k: KernelKind,
        positions: &[[f64; 3]],
        forces: &[[f64; 3]],
        field: &mut ForceField,
    ) {
        assert_eq!(positions.len(), forces.len(), "one force per node");
        assert!(
            positions.len() < u32::MAX as usize,
            "more than 2³² − 1 nodes on one rank"
        );
        assert!(
            Self::applies(grid),
            "fused spreading on a lattice it does not apply to"
        );
        let window = RowWindow::whole(grid);
        match k {
            KernelKind::TwoPoint => {
                bucket::<kernel::TwoPoint, 2>(buf, grid, positions, &window);
                Self::stencils::<kernel::TwoPoint, 2>(buf, grid, positions, forces);
            }
            KernelKind::Peskin3 => {
                bucket::<kernel::Peskin3, 3>(buf, grid, positions, &window);
                Self::stencils::<kernel::Peskin3, 3>(buf, grid, positions, forces);
            }
            KernelKind::Peskin4 => {
                bucket::<kernel::Peskin4, 4>(buf, grid, positions, &window);
                Self::stencils::<kernel::Peskin4, 4>(buf, grid, positions, forces);
            }
        }
        let w = k.width();
        let [_, ny, nz] = grid.size;
        let start = &buf.start;
        let filled = |y: usize, z: usize| start[y + ny * z + 1] > start[y + ny * z];
        // A row is reached when a stencil starts in one of the W × W rows at or before it.
        let periodic_z = grid.periodic_z;
        field.plan_rows(|row| {
            let (y, z) = (row % ny, row / ny);
            (0..w.min(nz)).any(|dz| {
                let p = z as i64 - dz as i64;
                let p = if p >= 0 {
                    p as usize
                } else if periodic_z {
                    (p + nz as i64) as usize
                } else {
                    return false;
                };
                (0..w.min(ny)).any(|dy| filled((y + ny - dy) % ny, p))
            })
        });
    }

    /// Each node's stencil and force, in bucket order, computed once for the W² rows that
    /// gather it: the first x cell (wrapped), the weights of [`stencil`] bit for bit, the force.
    fn stencils<K: Delta<W>, const W: usize>(
        buf: &mut SpreadBuffers,
        grid: &Grid,
        positions: &[[f64; 3]],
        forces: &[[f64; 3]],
    ) {
        let periods = grid.periods();
        let stride = 3 * W + 4;
        let SpreadBuffers {
            order, stencils, ..
        } = buf;
        stencils.resize(order.len() * stride, 0.0);
        stencils
            .par_chunks_mut(512 * stride)
            .zip(order.par_chunks(512))
            .for_each(|(out, nodes)| {
                for (j, (rec, &n)) in out.chunks_exact_mut(stride).zip(nodes).enumerate() {
                    if let Some(&m) = nodes.get(j + 2 * LOOKAHEAD) {
                        prefetch_cells(positions, m as usize);
                        prefetch_cells(forces, m as usize);
                    }
                    let s = stencil::<K, W>(&periods, &positions[n as usize]);
                    rec[0] = s.cells[0][0] as f64;
                    for a in 0..3 {
                        rec[1 + a * W..1 + (a + 1) * W].copy_from_slice(&s.weights[a]);
                    }
                    rec[1 + 3 * W..].copy_from_slice(&forces[n as usize]);
                }
            });
    }

    /// The rows' forces of the nodes bucketed by [`Self::prepare`] (the same `positions`,
    /// unmoved since), for the sweep.
    pub fn view(buf: &'a SpreadBuffers, grid: &Grid, k: KernelKind) -> Self {
        assert_eq!(
            buf.stencils.len(),
            buf.order.len() * (3 * k.width() + 4),
            "prepare the fused spreading first"
        );
        FusedSpread {
            grid: *grid,
            kernel: k,
            stencils: &buf.stencils,
            start: &buf.start,
            order: &buf.order,
        }
    }

    /// [`crate::fluid::RowForces::add_row`] for one kernel.
    fn add_row_k<const W: usize>(&self, y: usize, z: usize, cells: &mut [[f64; 3]]) {
        let [nx, ny, nz] = self.grid.size;
        let stride = 3 * W + 4;
        // The start rows whose stencils reach row y: ascending (the separate spreading visits
        // a plane's rows in index order), each once.
        let mut rows = [0usize; W];
        let mut n_rows = 0;
        for dy in 0..W {
            let r = (y + ny * W - dy) % ny;
            if !rows[..n_rows].contains(&r) {
                rows[n_rows] = r;
                n_rows += 1;
            }
        }
        rows[..n_rows].sort_unstable();
        // The start planes, from z − (W − 1) up to z (the order of the separate spreading's
        // slabs), wrapped in a periodic box and cut at the bottom wall otherwise.
        for dz in (0..W).rev() {
            let p = z as i64 - dz as i64;
            let plane = if p >= 0 {
                p as usize
            } else if self.grid.periodic_z {
                (p + nz as i64) as usize
            } else {
                continue;
            };
            // the stencil's z weight that falls on plane z
            let c = (z + nz - plane) % nz;
            for &r in &rows[..n_rows] {
                let bucket = r + ny * plane;
                let b = (y + ny - r) % ny;
                let recs =
                    &self.stencils[self.start[bucket] * stride..self.start[bucket + 1] * stride];
                for rec in recs.chunks_exact(stride) {
                    let x0 = rec[0] as usize;
                    let wx = &rec[1..1 + W];
                    let wyz = rec[1 + W + b] * rec[1 + 2 * W + c];
                    let f = &rec[1 + 3 * W..];
                    for a in 0..W {
                        let w = wx[a] * wyz;
                        let x = if x0 + a < nx { x0 + a } else { (x0 + a) % nx };
                        let cell = &mut cells[x];
                        cell[0] += w * f[0];
                        cell[1] += w * f[1];
                        cell[2] += w * f[2];
                    }
                }
            }
        }
    }
}

impl crate::fluid::RowForces for FusedSpread<'_> {
    fn add_row(&self, y: usize, z: usize, cells: &mut [[f64; 3]]) {
        match self.kernel {
            KernelKind::TwoPoint => self.add_row_k::<2>(y, z, cells),
            KernelKind::Peskin3 => self.add_row_k::<3>(y, z, cells),
            KernelKind::Peskin4 => self.add_row_k::<4>(y, z, cells),
        }
    }
    fn records(&self) -> Option<crate::fluid::SpreadRecords<'_>> {
        Some(crate::fluid::SpreadRecords {
            width: self.kernel.width(),
            stencils: self.stencils,
            start: self.start,
            order: self.order,
            periodic_z: self.grid.periodic_z,
        })
    }
}

/// Does the stencil of a node at `p` start (wrapped) in a row y ∈ `block[0]` of a plane
/// z ∈ `block[1]`? The first row and plane only: no weights are needed to pick the nodes.
pub fn starts_in(
    grid: &Grid,
    k: KernelKind,
    p: &[f64; 3],
    block: &[std::ops::Range<usize>; 2],
) -> bool {
    let [_, ny, nz] = grid.size;
    block[0].contains(&(k.span(p[1]).0.rem_euclid(ny as i64) as usize))
        && block[1].contains(&(k.span(p[2]).0.rem_euclid(nz as i64) as usize))
}

/// Interpolates the fluid velocity (via `velocity(cell)`) at every node, in parallel.
pub fn interpolate(
    grid: &Grid,
    k: KernelKind,
    positions: &[[f64; 3]],
    velocity: impl Fn(usize) -> [f64; 3] + Sync,
    out: &mut [[f64; 3]],
) {
    let nx = grid.size[0];
    interpolate_rows(grid, k, positions, |row, x| velocity(row * nx + x), out)
}

/// Where the interpolation reads the velocity: by lattice row (y + ny z) and x, so that a
/// per-row property (the force field's row mask) is found once per stencil row. Any
/// `Fn(row, x) -> u` is one.
pub trait VelocityRows: Sync {
    fn at(&self, row: usize, x: usize) -> [f64; 3];
    /// A hint that cell x of `row` will be read soon (none by default).
    #[inline(always)]
    fn prefetch(&self, _row: usize, _x: usize) {}
}

impl<S: crate::fluid::Storage> VelocityRows for crate::fluid::StepVelocity<'_, S> {
    #[inline(always)]
    fn at(&self, row: usize, x: usize) -> [f64; 3] {
        self.0.step_velocity_in_row(row, x)
    }
    #[inline(always)]
    fn prefetch(&self, row: usize, x: usize) {
        self.0.prefetch_step_velocity(row, x)
    }
}

impl<F: Fn(usize, usize) -> [f64; 3] + Sync> VelocityRows for F {
    #[inline(always)]
    fn at(&self, row: usize, x: usize) -> [f64; 3] {
        self(row, x)
    }
}

/// [`interpolate`] with the velocity looked up by lattice row and x ([`VelocityRows`]).
pub fn interpolate_rows(
    grid: &Grid,
    k: KernelKind,
    positions: &[[f64; 3]],
    velocity: impl VelocityRows,
    out: &mut [[f64; 3]],
) {
    match k {
        KernelKind::TwoPoint => {
            interpolate_k::<kernel::TwoPoint, 2>(grid, positions, &velocity, out)
        }
        KernelKind::Peskin3 => interpolate_k::<kernel::Peskin3, 3>(grid, positions, &velocity, out),
        KernelKind::Peskin4 => interpolate_k::<kernel::Peskin4, 4>(grid, positions, &velocity, out),
    }
}

/// Nodes ahead of the one being interpolated or spread whose lattice cells are asked for:
/// the stencil cells of a node are scattered over W² rows, and waiting for each of them in
/// turn made both passes latency-bound (twice as slow on the 400-capsule suspension).
const LOOKAHEAD: usize = 12;

/// Calls `row(y, z, x)` for the W² lattice rows of the stencil of a node at `p` (z outer, y
/// inner, not wrapped: y and z may pass the lattice's last row and plane by up to W − 1) with
/// the stencil's first x cell: what a look-ahead asks the memory for.
#[inline(always)]
fn stencil_rows<K: Delta<W>, const W: usize>(
    periods: &[Period; 3],
    p: &[f64; 3],
    mut row: impl FnMut(usize, usize, usize),
) {
    let [x, y, z] = first_cells::<K, W>(periods, p);
    for c in 0..W {
        for b in 0..W {
            row(y + b, z + c, x);
        }
    }
}

/// [`interpolate_rows`] for one kernel: u = Σ_c Σ_b Σ_a (φ_a (φ_b φ_c)) u(a, b, c), summed
/// in that order.
fn interpolate_k<K: Delta<W>, const W: usize>(
    grid: &Grid,
    positions: &[[f64; 3]],
    velocity: &impl VelocityRows,
    out: &mut [[f64; 3]],
) {
    assert_eq!(positions.len(), out.len(), "one velocity per node");
    let ny = grid.size[1];
    let periods = grid.periods();
    out.par_chunks_mut(512)
        .zip(positions.par_chunks(512))
        .for_each(|(out, positions)| {
            for (j, (u, p)) in out.iter_mut().zip(positions).enumerate() {
                if let Some(q) = positions.get(j + LOOKAHEAD) {
                    // Only a hint: a wrong cell near a periodic edge costs nothing.
                    let nz = grid.size[2];
                    stencil_rows::<K, W>(&periods, q, |yy, zz, x| {
                        let yy = if yy < ny { yy } else { yy - ny };
                        let zz = if zz < nz { zz } else { zz - nz };
                        velocity.prefetch(yy + ny * zz, x);
                    });
                }
                assert!(
                    grid.outside(K::KIND, p[2]).is_none(),
                    "node outside the fluid: call check_inside first"
                );
                let s = stencil::<K, W>(&periods, p);
                let [xs, ys, zs] = s.cells;
                let [wx, wy, wz] = s.weights;
                let mut acc = [0.0; 3];
                for c in 0..W {
                    for b in 0..W {
                        let wyz = wy[b] * wz[c];
                        let row = ys[b] + ny * zs[c];
                        for a in 0..W {
                            let w = wx[a] * wyz;
                            let v = velocity.at(row, xs[a]);
                            acc[0] += w * v[0];
                            acc[1] += w * v[1];
                            acc[2] += w * v[2];
                        }
                    }
                }
                *u = acc;
            }
        });
}

/// [`interpolate_rows`] for the nodes whose stencil starts (wrapped) in the `block` of rows and
/// planes ([`starts_in`]), the share of one rank of a distributed run: writes their
/// velocities into `out` and returns their indices (ascending); the other entries of `out` are
/// left as they are. The arithmetic of each node is that of [`interpolate_rows`].
pub fn interpolate_starting_in(
    grid: &Grid,
    k: KernelKind,
    positions: &[[f64; 3]],
    block: [std::ops::Range<usize>; 2],
    velocity: impl VelocityRows,
    out: &mut [[f64; 3]],
) -> Vec<usize> {
    let mine: Vec<usize> = positions
        .par_iter()
        .enumerate()
        .filter(|(_, p)| starts_in(grid, k, p, &block))
        .map(|(n, _)| n)
        .collect();
    let picked: Vec<[f64; 3]> = mine.iter().map(|&n| positions[n]).collect();
    let mut u = vec![[0.0; 3]; mine.len()];
    interpolate_rows(grid, k, &picked, velocity, &mut u);
    for (&n, v) in mine.iter().zip(&u) {
        out[n] = *v;
    }
    mine
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    const ALL: [KernelKind; 3] = KernelKind::ALL;

    /// `n` nodes at random unwrapped positions (x and y beyond the box on both sides, z
    /// between the walls or anywhere in a periodic box) with random forces whose magnitudes
    /// spread over `decades` decades.
    fn random_nodes(
        rng: &mut ChaCha8Rng,
        g: &Grid,
        n: usize,
        decades: f64,
    ) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
        let mut next = || rng.random::<f64>();
        let (mut pos, mut frc) = (Vec::new(), Vec::new());
        for _ in 0..n {
            let z = if g.periodic_z {
                -5.0 + 20.0 * next()
            } else {
                2.0 + (g.size[2] as f64 - 5.0) * next()
            };
            pos.push([-10.0 + 30.0 * next(), 20.0 * next() - 3.0, z]);
            let scale = 10f64.powf(decades * (next() - 0.5));
            frc.push([next() - 0.5, next() - 0.5, next() - 0.5].map(|v| v * scale));
        }
        (pos, frc)
    }

    fn grid() -> Grid {
        Grid {
            size: [7, 6, 9],
            periodic_z: false,
        }
    }

    #[test]
    fn spreading_conserves_the_total_force_also_across_the_periodic_boundary() {
        let g = grid();
        for k in ALL {
            let mut field = ForceField::new(7, 6, 9);
            // Nodes straddling x = 0 and y = Ny (unwrapped coordinates outside the box).
            let pos = [
                [-0.3, 2.2, 4.1],
                [6.8, 5.7, 3.3],
                [13.6, -4.9, 5.5],
                [3.0, 3.0, 4.0],
            ];
            let frc = [
                [1.0, 2.0, -1.0],
                [0.5, -0.25, 2.0],
                [-3.0, 1.0, 0.1],
                [0.7, 0.7, 0.7],
            ];
            check_inside(&g, k, &pos, |n| (0, n)).unwrap();
            spread(&g, k, &pos, &frc, &mut field);
            let t = field.total();
            for a in 0..3 {
                let s: f64 = frc.iter().map(|f| f[a]).sum();
                assert!((t[a] - s).abs() < 1e-14, "{k:?} axis {a}: {} vs {s}", t[a]);
            }
        }
    }

    #[test]
    fn interpolation_of_a_linear_field_is_exact_and_wraps() {
        let g = Grid {
            size: [7, 6, 9],
            periodic_z: false,
        };
        // u linear in z (no wrap in z), periodic-compatible constant in x, y plus a wrapped
        // check: a field linear in x within the stencil but wrapped via the index.
        let vel = |cell: usize| -> [f64; 3] {
            let z = (cell / 42) as f64;
            [0.1 + 0.02 * z, -0.03 * z, 0.5]
        };
        for k in ALL {
            let pos = [[3.3, 2.7, 4.45], [-0.5, 5.9, 2.6], [20.25, -7.1, 6.0]];
            let mut out = [[0.0; 3]; 3];
            interpolate(&g, k, &pos, vel, &mut out);
            for (p, u) in pos.iter().zip(&out) {
                let e = [0.1 + 0.02 * p[2], -0.03 * p[2], 0.5];
                for a in 0..3 {
                    assert!(
                        (u[a] - e[a]).abs() < 1e-14,
                        "{k:?} at {p:?}: {u:?} vs {e:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_stencil_through_a_wall_is_an_error_naming_the_node() {
        let g = grid();
        let e = check_inside(
            &g,
            KernelKind::Peskin4,
            &[[1.0, 1.0, 4.0], [1.0, 1.0, 0.7]],
            |n| (3, n),
        )
        .unwrap_err();
        assert_eq!((e.capsule, e.node, e.plane), (3, 1, -1));
        assert!(e.to_string().contains("capsule 3, node 1"));
        // The 2-point kernel reaches planes 0 and 1 from z = 0.7: fine.
        assert!(check_inside(&g, KernelKind::TwoPoint, &[[1.0, 1.0, 0.7]], |n| (0, n)).is_ok());
        assert!(check_inside(&g, KernelKind::TwoPoint, &[[1.0, 1.0, 8.2]], |n| (0, n)).is_err());
    }

    /// The slab-parallel spreading against the plain node-by-node sum, and bitwise the same with
    /// 1 and 3 threads (which cut the lattice into slabs of different sizes), between walls and
    /// in periodic boxes (one thinner than a stencil).
    #[test]
    fn parallel_spreading_matches_the_serial_sum_for_any_thread_count() {
        // Slabs of 5 and 4 planes (1 and 3 threads) between walls, of 10 and 4 in the tall
        // periodic box, one slab in the thin one.
        for (size, periodic_z) in [
            ([9, 7, 23], false),
            ([6, 5, 9], true),
            ([5, 4, 40], true),
            ([5, 4, 3], true),
        ] {
            let g = Grid { size, periodic_z };
            let (pos, frc) = random_nodes(&mut ChaCha8Rng::seed_from_u64(7), &g, 500, 0.0);
            for k in ALL {
                let run = |threads: usize| {
                    let pool = rayon::ThreadPoolBuilder::new()
                        .num_threads(threads)
                        .build()
                        .unwrap();
                    let mut field = ForceField::new(size[0], size[1], size[2]);
                    pool.install(|| spread(&g, k, &pos, &frc, &mut field));
                    field
                };
                let (a, b) = (run(1), run(3));
                let mut serial = ForceField::new(size[0], size[1], size[2]);
                for (p, f) in pos.iter().zip(&frc) {
                    let s = g.stencil(k, *p).unwrap();
                    g.for_each(&s, |cell, w| {
                        serial.add(cell, [w * f[0], w * f[1], w * f[2]])
                    });
                }
                let n = size.iter().product::<usize>();
                for c in 0..n {
                    let (fa, fb, fs) = (a.get(c), b.get(c), serial.get(c));
                    for d in 0..3 {
                        assert_eq!(fa[d].to_bits(), fb[d].to_bits(), "{k:?} {size:?} cell {c}");
                        assert!((fa[d] - fs[d]).abs() < 1e-13, "{k:?} {size:?} cell {c}");
                    }
                    assert_eq!(a.row_active(c / size[0]), serial.row_active(c / size[0]));
                }
            }
        }
    }

    /// The fused spreading (buckets and stencils first, then each active row gathered on its
    /// own, as the fluid's sweep does) against the separate pass: bitwise the same field and
    /// the same active rows, with 1 and 3 threads, between walls and in periodic boxes, with
    /// and without a uniform force, over two steps (the second finds the rows of the first
    /// to reset).
    #[test]
    fn fused_spreading_is_bitwise_the_separate_pass() {
        for (size, periodic_z) in [
            ([9, 7, 23], false),
            ([6, 5, 9], true),
            ([5, 4, 40], true),
            ([16, 12, 10], false),
        ] {
            let g = Grid { size, periodic_z };
            assert!(FusedSpread::applies(&g));
            let mut rng = ChaCha8Rng::seed_from_u64(size.iter().product::<usize>() as u64);
            // Dense enough that most cells sum many contributions, of magnitudes (four
            // decades) that make the order of the sum show in the last bits.
            let steps: Vec<_> = (0..2)
                .map(|_| random_nodes(&mut rng, &g, 4000, 4.0))
                .collect();
            for k in ALL {
                for uniform in [None, Some([1e-3, -2e-4, 0.0])] {
                    let run = |threads: usize, fused: bool| {
                        let pool = rayon::ThreadPoolBuilder::new()
                            .num_threads(threads)
                            .build()
                            .unwrap();
                        let mut field = ForceField::new(size[0], size[1], size[2]);
                        field.set_uniform(uniform);
                        let mut buf = SpreadBuffers::default();
                        let window = RowWindow::whole(&g);
                        pool.install(|| {
                            for (pos, frc) in &steps {
                                if fused {
                                    FusedSpread::prepare(&mut buf, &g, k, pos, frc, &mut field);
                                    let rows = FusedSpread::view(&buf, &g, k);
                                    field.fill_active_rows(size[1], &rows);
                                } else {
                                    spread_afresh(&mut buf, &g, k, pos, frc, &mut field, &window);
                                }
                            }
                        });
                        field
                    };
                    let reference = run(1, false);
                    for (threads, fused) in [(1, true), (3, true), (3, false)] {
                        let f = run(threads, fused);
                        for c in 0..size.iter().product::<usize>() {
                            let (a, b) = (f.get(c), reference.get(c));
                            for d in 0..3 {
                                assert_eq!(
                                    a[d].to_bits(),
                                    b[d].to_bits(),
                                    "{k:?} {size:?} {uniform:?} threads {threads} fused {fused}: cell {c}"
                                );
                            }
                            assert_eq!(
                                f.row_active(c / size[0]),
                                reference.row_active(c / size[0])
                            );
                        }
                    }
                }
            }
        }
        // Where the separate pass's one slab holds the whole periodic box, the orders differ.
        assert!(!FusedSpread::applies(&Grid {
            size: [5, 4, 3],
            periodic_z: true
        }));
    }
}
