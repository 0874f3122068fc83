//! Immersed-boundary coupling (DESIGN.md §4; the paper's eq. (ibm_force_d)): spreading nodal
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

use crate::config::KernelKind;
use crate::fluid::ForceField;
use kernel::MAX_WIDTH;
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

/// The 3D stencil of a point: linear cell indices and weights.
#[derive(Clone, Copy, Debug)]
struct Stencil3 {
    sx: kernel::Stencil1,
    sy: kernel::Stencil1,
    sz: kernel::Stencil1,
}

impl Grid {
    #[inline]
    fn stencil(&self, k: KernelKind, p: [f64; 3]) -> Result<Stencil3, i64> {
        let sz = k.stencil(p[2]);
        if !self.periodic_z {
            let last = sz.first + sz.width as i64 - 1;
            if sz.first < 0 {
                return Err(sz.first);
            }
            if last >= self.size[2] as i64 {
                return Err(last);
            }
        }
        Ok(Stencil3 {
            sx: k.stencil(p[0]),
            sy: k.stencil(p[1]),
            sz,
        })
    }

    /// Calls `f(cell, weight)` for every lattice cell of the stencil (the serial reference of
    /// the tests).
    #[cfg(test)]
    fn for_each(&self, s: &Stencil3, mut f: impl FnMut(usize, f64)) {
        let [nx, ny, _] = self.size;
        let (xs, ys, zs) = self.wrapped(s);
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

    /// The wrapped lattice indices of a stencil along x, y and z: one Euclidean remainder per
    /// axis (node coordinates stay unwrapped and may lie many box lengths away), then steps.
    #[inline]
    fn wrapped(
        &self,
        s: &Stencil3,
    ) -> ([usize; MAX_WIDTH], [usize; MAX_WIDTH], [usize; MAX_WIDTH]) {
        #[inline]
        fn axis(st: &kernel::Stencil1, n: usize) -> [usize; MAX_WIDTH] {
            let first = st.first.rem_euclid(n as i64) as usize;
            let mut out = [0; MAX_WIDTH];
            for (k, o) in out.iter_mut().enumerate().take(st.width) {
                let v = first + k;
                *o = if v < n { v } else { v % n };
            }
            out
        }
        let [nx, ny, nz] = self.size;
        (axis(&s.sx, nx), axis(&s.sy, ny), axis(&s.sz, nz))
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
    for (n, p) in positions.iter().enumerate() {
        if let Err(plane) = grid.stencil(k, *p) {
            let (capsule, node) = capsule_of(n);
            return Err(WallError {
                capsule,
                node,
                z: p[2],
                plane,
                nz: grid.size[2],
                kernel: k,
            });
        }
    }
    Ok(())
}

/// Lattice planes per slab of the parallel spreading: small enough for many slabs per thread,
/// large enough that most stencils fall in one slab.
const SLAB_PLANES: usize = 4;

/// Spreads nodal forces onto the force field (added to what it holds), in parallel over slabs
/// of [`SLAB_PLANES`] lattice planes: each slab adds the contributions of the nodes whose
/// stencils reach it, to its own cells only. Nodes are copied into buckets by the lattice row
/// their stencil starts in (in node order within a bucket) and visited bucket by bucket, so every
/// cell sums its contributions in an order fixed by the node positions alone: the result does
/// not depend on the thread count. Nodes must have passed [`check_inside`].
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
    first: Vec<u32>,
    /// (position, force) of every node, bucket after bucket (by the lattice row, y + ny z,
    /// where its stencil starts): the slabs read them in sequence, and consecutive nodes
    /// write to neighbouring cells, which stay in cache.
    sorted: Vec<([f64; 3], [f64; 3])>,
    start: Vec<usize>,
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
    let window = RowWindow {
        rows: 0..grid.size[1],
        offset: 0,
        field_ny: grid.size[1],
    };
    spread_window(buf, grid, k, positions, forces, field, &window)
}

/// The lattice rows y ∈ `rows` that a force field holds, at y − rows.start + `offset` of its
/// `field_ny` rows per plane: the whole lattice, or the y-slab of one rank of a distributed
/// run ([`crate::parallel`]), whose field has halo rows around the slab.
#[derive(Clone, Debug)]
pub struct RowWindow {
    pub rows: std::ops::Range<usize>,
    pub offset: usize,
    pub field_ny: usize,
}

/// [`spread_with`] onto the rows of `window` only (contributions to other rows are skipped).
/// Each cell adds its contributions in the order of the whole-lattice spreading (by the plane
/// and row where a stencil starts, then node order), so a slab holds bitwise what the same rows
/// of a serial field hold.
pub fn spread_window(
    buf: &mut SpreadBuffers,
    grid: &Grid,
    k: KernelKind,
    positions: &[[f64; 3]],
    forces: &[[f64; 3]],
    field: &mut ForceField,
    window: &RowWindow,
) {
    let [_, ny, nz] = grid.size;
    let (y0, y1, off, fny) = (
        window.rows.start,
        window.rows.end,
        window.offset,
        window.field_ny,
    );
    let stencil = |p: &[f64; 3]| {
        grid.stencil(k, *p)
            .expect("node outside the fluid: call check_inside first")
    };
    // Nodes bucketed by the (wrapped) plane their stencil starts in; stable, so in node order
    // within a plane.
    let SpreadBuffers {
        first,
        sorted,
        start,
    } = buf;
    let width = k.stencil(0.25).width as i64;
    // Nodes whose stencil misses the window's rows are left out (SKIP): a slab of a distributed
    // run buckets only the nodes near it. Dropping nodes keeps the order of the others, so each
    // cell still sums in the whole-lattice order.
    const SKIP: u32 = u32::MAX;
    let whole = y0 == 0 && y1 == ny;
    first.clear();
    positions
        .par_iter()
        .map(|p| {
            let s = stencil(p);
            let y = s.sy.first.rem_euclid(ny as i64) as usize;
            let z = s.sz.first.rem_euclid(nz as i64) as usize;
            // Rows y … y + width − 1 (wrapped) against y0 … y1 − 1.
            let hits = whole || (0..width as usize).any(|b| (y0..y1).contains(&((y + b) % ny)));
            if hits {
                (y + ny * z) as u32
            } else {
                SKIP
            }
        })
        .collect_into_vec(first);
    let rows = ny * nz;
    start.clear();
    start.resize(rows + 1, 0);
    let mut kept = 0;
    for &r in first.iter().filter(|&&r| r != SKIP) {
        start[r as usize + 1] += 1;
        kept += 1;
    }
    for r in 0..rows {
        start[r + 1] += start[r];
    }
    let mut fill: Vec<usize> = start[..rows].to_vec();
    sorted.resize(kept, ([0.0; 3], [0.0; 3]));
    for ((&z, p), f) in first.iter().zip(positions).zip(forces) {
        if z != SKIP {
            sorted[fill[z as usize]] = (*p, *f);
            fill[z as usize] += 1;
        }
    }
    let (sorted, start) = (&*sorted, &*start);
    field.par_slabs(SLAB_PLANES * fny, |row0, slab| {
        let z0 = row0 / fny;
        let z1 = (z0 + SLAB_PLANES).min(nz);
        // Stencils starting in planes z0 − (width − 1) … z1 − 1 reach the slab; in a periodic
        // box smaller than that range each plane is visited once.
        let lo = z0 as i64 - (width - 1);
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
            for (p, f) in &sorted[start[plane * ny]..start[(plane + 1) * ny]] {
                let s = stencil(p);
                let (xs, ys, zs) = grid.wrapped(&s);
                for c in 0..s.sz.width {
                    let z = zs[c];
                    if z < z0 || z >= z1 {
                        continue;
                    }
                    for b in 0..s.sy.width {
                        let y = ys[b];
                        if y < y0 || y >= y1 {
                            continue;
                        }
                        let wyz = s.sy.weights[b] * s.sz.weights[c];
                        let row = (y - y0 + off) + fny * z;
                        for a in 0..s.sx.width {
                            let w = s.sx.weights[a] * wyz;
                            slab.add(row, xs[a], [w * f[0], w * f[1], w * f[2]]);
                        }
                    }
                }
            }
        }
    });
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

/// [`interpolate`] with the velocity looked up by lattice row (y + ny z) and x, so that a
/// per-row property (the force field's row mask) is found once per stencil row.
pub fn interpolate_rows(
    grid: &Grid,
    k: KernelKind,
    positions: &[[f64; 3]],
    velocity: impl Fn(usize, usize) -> [f64; 3] + Sync,
    out: &mut [[f64; 3]],
) {
    let ny = grid.size[1];
    out.par_iter_mut()
        .zip(positions.par_iter())
        .for_each(|(u, p)| {
            let s = grid
                .stencil(k, *p)
                .expect("node outside the fluid: call check_inside first");
            let (xs, ys, zs) = grid.wrapped(&s);
            let mut acc = [0.0; 3];
            for c in 0..s.sz.width {
                for b in 0..s.sy.width {
                    let wyz = s.sy.weights[b] * s.sz.weights[c];
                    let row = ys[b] + ny * zs[c];
                    for a in 0..s.sx.width {
                        let w = s.sx.weights[a] * wyz;
                        let v = velocity(row, xs[a]);
                        acc[0] += w * v[0];
                        acc[1] += w * v[1];
                        acc[2] += w * v[2];
                    }
                }
            }
            *u = acc;
        });
}

/// [`interpolate_rows`] for the nodes whose stencil starts (wrapped) in a lattice row y ∈
/// `rows`, the share of one rank of a distributed run: writes their velocities into `out` and
/// returns their indices (ascending); the other entries of `out` are left as they are. The
/// arithmetic of each node is that of [`interpolate_rows`].
pub fn interpolate_starting_in(
    grid: &Grid,
    k: KernelKind,
    positions: &[[f64; 3]],
    rows: std::ops::Range<usize>,
    velocity: impl Fn(usize, usize) -> [f64; 3] + Sync,
    out: &mut [[f64; 3]],
) -> Vec<usize> {
    let ny = grid.size[1];
    let mine: Vec<usize> = positions
        .par_iter()
        .enumerate()
        // The first row of the y stencil only: no weights are needed to pick the nodes.
        .filter(|(_, p)| rows.contains(&(k.span(p[1]).0.rem_euclid(ny as i64) as usize)))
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

    const ALL: [KernelKind; 3] = KernelKind::ALL;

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
    /// 1 and 3 threads, between walls and in periodic boxes (one thinner than a stencil).
    #[test]
    fn parallel_spreading_matches_the_serial_sum_for_any_thread_count() {
        for (size, periodic_z) in [([9, 7, 23], false), ([6, 5, 9], true), ([5, 4, 3], true)] {
            let g = Grid { size, periodic_z };
            let mut pos = Vec::new();
            let mut frc = Vec::new();
            let mut r = 0.123_f64;
            let mut next = || {
                r = (r * 9301.0 + 49297.0) % 233280.0 / 233280.0;
                r
            };
            for _ in 0..500 {
                let z = if periodic_z {
                    -5.0 + 20.0 * next()
                } else {
                    2.0 + (size[2] as f64 - 5.0) * next()
                };
                pos.push([-10.0 + 30.0 * next(), 20.0 * next(), z]);
                frc.push([next() - 0.5, next() - 0.5, next() - 0.5]);
            }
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
}
