//! The fluid of one rank of a distributed run: a block of the global lattice
//! ([`super::Blocks`]: rows y0 … y1 − 1 of planes z0 … z1 − 1, whole in x) with halo rows and
//! planes around it, behind the same [`FluidSolver`] trait as the serial fluid, so the run
//! loop, the outputs and the stability checks are the serial ones.
//!
//! **Step.** The block is an ordinary [`Fluid`] of nx × (rows + 2h_y) × (planes + h_below +
//! h_above), periodic inside itself, streamed with two lattices (pull): h_y = 1 when y is split,
//! a halo plane on each side in z that faces another block instead of a wall (a side on a wall
//! keeps its bounce-back, [`Fluid::open_z_sides`]). Before each step the halos receive the
//! neighbours' edges in two stages — first the z halos (the five directions with c_z = +1 into
//! the lower halo plane, the five with c_z = −1 into the upper one, over the interior rows),
//! then the y halos over every local plane, the z halos included, so that the edge cells
//! receive (0, ±1, ±1) from the diagonal neighbour through the y neighbour's z halo. That is
//! all the interior pulls from outside, so every interior cell gathers exactly the populations
//! it would in the serial lattice and does the same arithmetic: the populations are bitwise
//! those of a serial run, with either streaming pattern (the AA pattern is bitwise equal to two
//! lattices). The halo cells are computed from wrapped data and never read before the next
//! exchange overwrites them.
//!
//! **Observables.** Row records of the interior rows ([`crate::fluid::stats`]) and per-row wall
//! exchanges (from the ranks holding the walls) are gathered and combined in global row order,
//! exactly as the serial fluid combines its own rows: mass, momentum, extremes and wall stresses
//! are bitwise the serial ones on every rank. Fields and populations are gathered in the global
//! layout (checkpoints are the serial format, so they resume on any number of ranks).
//!
//! Every method that returns a global quantity is collective: all ranks call it in the same
//! order, as the run loop does.

use super::{Blocks, Comm};
use crate::fluid::{
    sum_wall_rows, FieldStats, Fluid, ForceField, RowStats, Storage, WallExchange, ZBoundary,
};
use crate::ibm::KernelKind;
use crate::ibm::{self, Grid};
use crate::lattice::{self, C, Q};
use crate::solver::FluidSolver;
use std::ops::Range;
use std::sync::Arc;

/// The neighbours of a block and the halos it keeps.
#[derive(Clone, Copy, Debug)]
struct Halo {
    /// Halo rows on each side in y (1 when y is split, else 0).
    y: usize,
    /// Halo planes below and above (1 where that side faces another block).
    z: [usize; 2],
    /// The ranks before and after in y (periodic; `None` when y is not split).
    y_nb: [Option<usize>; 2],
    /// The ranks below and above in z (`None` at a wall, or when z is not split).
    z_nb: [Option<usize>; 2],
}

/// A block of the lattice on one rank.
pub struct DistributedFluid<S: Storage> {
    local: Fluid<S>,
    comm: Arc<dyn Comm>,
    size: [usize; 3],
    blocks: Blocks,
    halo: Halo,
    tau: f64,
    /// Directions with c_y = +1, c_y = −1, c_z = +1 and c_z = −1.
    y_up: Vec<usize>,
    y_down: Vec<usize>,
    z_up: Vec<usize>,
    z_down: Vec<usize>,
    /// Time spent in the halo exchange and bytes sent, since construction.
    halo_seconds: f64,
    halo_bytes: u64,
}

impl<S: Storage> DistributedFluid<S> {
    /// This rank's block of an nx × ny × nz lattice at rest, split into `blocks` ([b_x, b_y,
    /// b_z], `domain.blocks`) or automatically ([`Blocks::new`], at least
    /// [`super::decomposition::MIN_ROWS`] rows and planes per block).
    pub fn new(
        comm: Arc<dyn Comm>,
        size: [usize; 3],
        tau: f64,
        boundary: ZBoundary,
        blocks: Option<[usize; 3]>,
    ) -> Result<Self, String> {
        let blocks = Blocks::new(size, comm.size(), blocks, 0)?;
        let (iy, iz) = blocks.coords(comm.rank());
        let (by, bz) = (blocks.y.parts(), blocks.z.parts());
        let periodic_z = boundary == ZBoundary::Periodic;
        let y_nb = if by > 1 {
            [
                Some(blocks.rank_at((iy + by - 1) % by, iz)),
                Some(blocks.rank_at((iy + 1) % by, iz)),
            ]
        } else {
            [None, None]
        };
        let z_nb = [
            (bz > 1 && (iz > 0 || periodic_z)).then(|| blocks.rank_at(iy, (iz + bz - 1) % bz)),
            (bz > 1 && (iz + 1 < bz || periodic_z)).then(|| blocks.rank_at(iy, (iz + 1) % bz)),
        ];
        let halo = Halo {
            y: usize::from(by > 1),
            z: z_nb.map(|n| usize::from(n.is_some())),
            y_nb,
            z_nb,
        };
        let [ys, zs] = blocks.block(comm.rank());
        let mut local = Fluid::new(
            [
                size[0],
                ys.len() + 2 * halo.y,
                zs.len() + halo.z[0] + halo.z[1],
            ],
            tau,
            boundary,
        );
        local.open_z_sides(halo.z[0] == 1, halo.z[1] == 1);
        let dirs = |a: usize, c: i32| (0..Q).filter(|&i| C[i][a] == c).collect::<Vec<_>>();
        Ok(Self {
            local,
            comm,
            size,
            blocks,
            halo,
            tau,
            y_up: dirs(1, 1),
            y_down: dirs(1, -1),
            z_up: dirs(2, 1),
            z_down: dirs(2, -1),
            halo_seconds: 0.0,
            halo_bytes: 0,
        })
    }

    /// The global rows y and planes z of this rank.
    pub fn block(&self) -> [Range<usize>; 2] {
        self.blocks.block(self.comm.rank())
    }

    /// The blocks of the whole lattice.
    pub fn blocks(&self) -> &Blocks {
        &self.blocks
    }

    /// The local rows and planes (of the block's own lattice) holding the interior.
    fn interior(&self) -> [Range<usize>; 2] {
        let [ys, zs] = self.block();
        [
            self.halo.y..self.halo.y + ys.len(),
            self.halo.z[0]..self.halo.z[0] + zs.len(),
        ]
    }

    /// Seconds spent in the halo exchange and bytes this rank sent in it, since construction.
    pub fn halo_cost(&self) -> (f64, u64) {
        (self.halo_seconds, self.halo_bytes)
    }

    /// Fills the halos from the neighbours' edges: the z halos over the interior rows, then
    /// the y halos over every local plane (see the module documentation).
    fn exchange_halos(&mut self) {
        let t = std::time::Instant::now();
        let [ly, lz] = self.interior();
        let nx = self.size[0];
        let mut sent = 0;
        if self.blocks.z.parts() > 1 {
            let [below, above] = self.halo.z_nb;
            let len = self.z_up.len() * ly.len() * nx;
            // Up: the top interior plane's c_z = +1 directions into the plane below the next.
            let mut out = Vec::new();
            if above.is_some() {
                self.local
                    .pack(ly.clone(), lz.end - 1..lz.end, &self.z_up, &mut out);
            }
            let got = self.comm.exchange(above, &out, below, len);
            if below.is_some() {
                self.local
                    .unpack(ly.clone(), lz.start - 1..lz.start, &self.z_up, &got);
            }
            sent += out.len();
            out.clear();
            if below.is_some() {
                self.local
                    .pack(ly.clone(), lz.start..lz.start + 1, &self.z_down, &mut out);
            }
            let got = self.comm.exchange(below, &out, above, len);
            if above.is_some() {
                self.local
                    .unpack(ly.clone(), lz.end..lz.end + 1, &self.z_down, &got);
            }
            sent += out.len();
        }
        if self.blocks.y.parts() > 1 {
            let [prev, next] = self.halo.y_nb;
            let planes = 0..self.local.size()[2];
            let len = self.y_up.len() * planes.len() * nx;
            let mut out = Vec::new();
            self.local
                .pack(ly.end - 1..ly.end, planes.clone(), &self.y_up, &mut out);
            let got = self.comm.exchange(next, &out, prev, len);
            self.local
                .unpack(ly.start - 1..ly.start, planes.clone(), &self.y_up, &got);
            sent += out.len();
            out.clear();
            self.local.pack(
                ly.start..ly.start + 1,
                planes.clone(),
                &self.y_down,
                &mut out,
            );
            let got = self.comm.exchange(prev, &out, next, len);
            self.local
                .unpack(ly.end..ly.end + 1, planes, &self.y_down, &got);
            sent += out.len();
        }
        self.halo_seconds += t.elapsed().as_secs_f64();
        // On the wire: the storage precision (f32 runs could send half of this).
        self.halo_bytes += (8 * sent) as u64;
    }

    /// Each rank's interior row records, gathered, in global row order.
    fn global_rows(&self) -> Vec<RowStats> {
        let [_, ny, nz] = self.size;
        let [ly, lz] = self.interior();
        let lny = self.local.size()[1];
        // Rows of the block lattice in (z, y) order: contiguous runs of the interior per plane.
        let mut buf = Vec::with_capacity(lz.len() * ly.len() * RowStats::LEN);
        for z in lz {
            let r0 = ly.start + lny * z;
            for s in self.local.row_stats(r0..r0 + ly.len()) {
                s.to_f64s(&mut buf);
            }
        }
        let all = self.comm.all_gather(&buf);
        let mut out = Vec::with_capacity(ny * nz);
        for z in 0..nz {
            for y in 0..ny {
                let r = self.blocks.owner(y, z);
                let [ys, zs] = self.blocks.block(r);
                let k = (y - ys.start) + ys.len() * (z - zs.start);
                out.push(RowStats::from_f64s(
                    &all[r][k * RowStats::LEN..(k + 1) * RowStats::LEN],
                ));
            }
        }
        out
    }

    /// The wall exchanges of every row y, gathered in global order: the bottom ones from the
    /// ranks of the first z-slab, the top ones from those of the last.
    fn global_wall_rows(&self) -> Vec<WallExchange> {
        let [ly, _] = self.interior();
        let mut buf = Vec::new();
        for w in &self.local.wall_rows()[ly] {
            buf.extend_from_slice(&w.bottom);
            buf.extend_from_slice(&w.top);
        }
        let all = self.comm.all_gather(&buf);
        let (ny, bz) = (self.size[1], self.blocks.z.parts());
        (0..ny)
            .map(|y| {
                let iy = self.blocks.y.owner(y);
                let k = 6 * (y - self.blocks.y.rows(iy).start);
                let b = &all[self.blocks.rank_at(iy, 0)][k..k + 6];
                let t = &all[self.blocks.rank_at(iy, bz - 1)][k..k + 6];
                WallExchange {
                    bottom: [b[0], b[1], b[2]],
                    top: [t[3], t[4], t[5]],
                }
            })
            .collect()
    }

    /// Density and velocity of the interior, as (ρ, u_x, u_y, u_z) per cell in (z, y, x) order.
    fn interior_fields(&self) -> Vec<f64> {
        let [ly, lz] = self.interior();
        let (rho, u) = self.local.fields_of_rows(ly, lz);
        let mut buf = Vec::with_capacity(4 * rho.len());
        for (r, v) in rho.iter().zip(&u) {
            buf.extend_from_slice(&[*r, v[0], v[1], v[2]]);
        }
        buf
    }
}

impl<S: Storage> FluidSolver for DistributedFluid<S> {
    fn step(&mut self) {
        self.exchange_halos();
        self.local.step();
    }
    fn size(&self) -> [usize; 3] {
        self.size
    }
    fn cells(&self) -> usize {
        self.size.iter().product()
    }
    fn index(&self, x: usize, y: usize, z: usize) -> usize {
        x + self.size[0] * (y + self.size[1] * z)
    }
    fn force_field(&mut self) -> &mut ForceField {
        // The slab's own field with its halo: uniform body forces apply as they are, nodal
        // forces are spread onto the rows of `force_window`.
        &mut self.local.force
    }
    /// As [`Fluid::init_couette`] with the global plane index of every local plane (the same
    /// populations, bit for bit, as the serial lattice's).
    fn init_couette(&mut self, shear_rate: f64) {
        let zmid = 0.5 * (self.size[2] as f64 - 1.0);
        let [lnx, lny, lnz] = self.local.size();
        let z0 = self.block()[1].start as f64 - self.halo.z[0] as f64;
        for lz in 0..lnz {
            let z = z0 + lz as f64;
            let fz = lattice::couette_post_collision(shear_rate * (z - zmid), shear_rate, self.tau);
            for y in 0..lny {
                for x in 0..lnx {
                    let idx = self.local.index(x, y, lz);
                    self.local.set_populations(idx, &fz);
                }
            }
        }
    }
    fn init_rest(&mut self) {
        self.local.init_rest()
    }
    fn init_uniform(&mut self, u: [f64; 3]) {
        self.local.init_uniform(u)
    }
    fn stats(&self) -> FieldStats {
        FieldStats::combine(self.size[0], self.size[1], &self.global_rows())
    }
    fn mass(&self) -> f64 {
        self.stats().mass
    }
    fn momentum(&self) -> [f64; 3] {
        self.stats().momentum
    }
    fn max_speed(&self) -> (f64, usize) {
        self.stats().max_speed
    }
    fn wall_shear_stress(&self) -> (f64, f64) {
        let wall = sum_wall_rows(&self.global_wall_rows());
        let area = (self.size[0] * self.size[1]) as f64;
        (-wall.top[0] / area, wall.bottom[0] / area)
    }
    fn fields(&self) -> (Vec<f64>, Vec<[f64; 3]>) {
        let [nx, ny, nz] = self.size;
        let all = self.comm.all_gather(&self.interior_fields());
        let mut rho = vec![0.0; nx * ny * nz];
        let mut u = vec![[0.0; 3]; nx * ny * nz];
        for (r, part) in all.iter().enumerate() {
            let [ys, zs] = self.blocks.block(r);
            for (k, c) in part.chunks_exact(4).enumerate() {
                let (x, row) = (k % nx, k / nx);
                let (yl, zl) = (row % ys.len(), row / ys.len());
                let idx = x + nx * (ys.start + yl + ny * (zs.start + zl));
                rho[idx] = c[0];
                u[idx] = [c[1], c[2], c[3]];
            }
        }
        (rho, u)
    }
    /// The block plus the first plane of the block above and the first row of the block
    /// after (and their common row), so that the pieces share their boundary points; the last
    /// blocks end at ny − 1 and nz − 1 (the periodic images are not part of the whole extent).
    /// The plane comes first, then the row over the planes including it, so the corner arrives
    /// through the neighbour in y.
    fn piece_fields(&self) -> ([usize; 4], Vec<f64>, Vec<[f64; 3]>) {
        let [nx, _, _] = self.size;
        let [ys, zs] = self.block();
        let (iy, iz) = self.blocks.coords(self.comm.rank());
        let (by, bz) = (self.blocks.y.parts(), self.blocks.z.parts());
        let (h, d) = (ys.len(), zs.len());
        let mut cells = self.interior_fields();
        // Only the block below (before) needs this block's first plane (row).
        let below = (iz > 0).then(|| self.blocks.rank_at(iy, iz - 1));
        let above = (iz + 1 < bz).then(|| self.blocks.rank_at(iy, iz + 1));
        let ez = usize::from(above.is_some());
        let first_plane = cells[..4 * nx * h].to_vec();
        cells.extend(self.comm.exchange(below, &first_plane, above, 4 * nx * h));
        let before = (iy > 0).then(|| self.blocks.rank_at(iy - 1, iz));
        let after = (iy + 1 < by).then(|| self.blocks.rank_at(iy + 1, iz));
        let ey = usize::from(after.is_some());
        let first_row: Vec<f64> = (0..d + ez)
            .flat_map(|z| cells[4 * nx * h * z..4 * nx * (h * z + 1)].iter().copied())
            .collect();
        let next = self
            .comm
            .exchange(before, &first_row, after, 4 * nx * (d + ez));
        let mut rho = Vec::with_capacity(nx * (h + ey) * (d + ez));
        let mut u = Vec::with_capacity(nx * (h + ey) * (d + ez));
        for z in 0..d + ez {
            let plane = &cells[4 * nx * h * z..4 * nx * h * (z + 1)];
            let extra = if ey == 1 {
                &next[4 * nx * z..4 * nx * (z + 1)]
            } else {
                &[][..]
            };
            for c in plane.chunks_exact(4).chain(extra.chunks_exact(4)) {
                rho.push(c[0]);
                u.push([c[1], c[2], c[3]]);
            }
        }
        (
            [ys.start, ys.end - 1 + ey, zs.start, zs.end - 1 + ez],
            rho,
            u,
        )
    }
    fn steps(&self) -> u64 {
        self.local.steps()
    }
    fn precision(&self) -> &'static str {
        S::NAME
    }
    /// The global populations in the serial layout on rank 0 (empty on the others, which
    /// never write a checkpoint).
    fn export_populations(&self) -> Vec<u8> {
        let [nx, ny, nz] = self.size;
        let [ly, lz] = self.interior();
        let block = self.local.export_rows(ly, lz);
        let Some(parts) = self.comm.gather_bytes(&block) else {
            return Vec::new();
        };
        let row = nx * S::BYTES;
        let mut out = vec![0u8; Q * nx * ny * nz * S::BYTES];
        for (r, part) in parts.iter().enumerate() {
            let [ys, zs] = self.blocks.block(r);
            for (k, chunk) in part.chunks_exact(row).enumerate() {
                // Block order (direction, z, y, x).
                let yl = k % ys.len();
                let zl = (k / ys.len()) % zs.len();
                let i = k / (ys.len() * zs.len());
                let g = (ys.start + yl) + ny * (zs.start + zl + nz * i);
                out[g * row..(g + 1) * row].copy_from_slice(chunk);
            }
        }
        out
    }
    /// Takes this rank's block out of the global populations (every rank reads the checkpoint).
    fn import_populations(&mut self, bytes: &[u8], steps: u64) -> Result<(), String> {
        let [nx, ny, nz] = self.size;
        let expected = Q * nx * ny * nz * S::BYTES;
        if bytes.len() != expected {
            return Err(format!(
                "population data has {} bytes, expected {expected} ({Q} x {} cells x {} B, {})",
                bytes.len(),
                nx * ny * nz,
                S::BYTES,
                S::NAME
            ));
        }
        let row = nx * S::BYTES;
        let [ys, zs] = self.block();
        let mut block = Vec::with_capacity(Q * zs.len() * ys.len() * row);
        for i in 0..Q {
            for z in zs.clone() {
                for y in ys.clone() {
                    let g = y + ny * (z + nz * i);
                    block.extend_from_slice(&bytes[g * row..(g + 1) * row]);
                }
            }
        }
        let [ly, lz] = self.interior();
        self.local.import_rows(ly, lz, &block)?;
        self.local.set_steps(steps);
        Ok(())
    }
    fn keep_step_velocity(&mut self, on: bool) {
        self.local.keep_step_velocity(on)
    }
    fn set_rates(&mut self, rates: crate::lattice::Rates) -> Result<(), String> {
        self.local.set_rates(rates)
    }
    /// The block's own rows and planes, inside its halo: spreading onto them sums each cell
    /// in the serial order ([`ibm::spread_window`]); every rank is given the nodes near it.
    fn force_window(&self, _grid: &Grid) -> ibm::RowWindow {
        let [rows, planes] = self.block();
        ibm::RowWindow {
            rows,
            offset: self.halo.y,
            field_ny: self.local.size()[1],
            planes,
            plane_offset: self.halo.z[0],
        }
    }
    /// Every node is interpolated by the rank holding the row where its stencil starts
    /// ([`FluidSolver::interpolate_own`]); the velocities are then gathered, so every rank has
    /// all of them, each computed exactly as the serial interpolation computes it. Collective.
    fn interpolate(
        &self,
        grid: &Grid,
        k: KernelKind,
        positions: &[[f64; 3]],
        out: &mut [[f64; 3]],
    ) {
        let mine = self.interpolate_own(grid, k, positions, out);
        let mut buf = Vec::with_capacity(4 * mine.len());
        for &n in &mine {
            buf.extend_from_slice(&[n as f64, out[n][0], out[n][1], out[n][2]]);
        }
        for part in self.comm.all_gather(&buf) {
            for c in part.chunks_exact(4) {
                out[c[0] as usize] = [c[1], c[2], c[3]];
            }
        }
    }
    fn own_block(&self) -> [Range<usize>; 2] {
        self.block()
    }
    fn blocks(&self) -> Option<Blocks> {
        Some(self.blocks.clone())
    }
    /// The nodes whose stencil starts in this block, from its own step velocities and those of
    /// the w − 1 first planes of the block above and rows of the block after (received in two
    /// stages, planes first, so the corner comes through the block after). Collective.
    fn interpolate_own(
        &self,
        grid: &Grid,
        k: KernelKind,
        positions: &[[f64; 3]],
        out: &mut [[f64; 3]],
    ) -> Vec<usize> {
        let [nx, ny, nz] = self.size;
        let [ys, zs] = self.block();
        let [ly, lz] = self.interior();
        let (h, d) = (ys.len(), zs.len());
        let need = k.width() - 1;
        for (parts, n, axis) in [
            (self.blocks.y.parts(), h, "rows"),
            (self.blocks.z.parts(), d, "planes"),
        ] {
            assert!(
                parts == 1 || n >= need,
                "a block of {n} {axis} is thinner than the {k:?} kernel's reach ({need})"
            );
        }
        let lny = self.local.size()[1];
        let own = |yl: usize, zl: usize, x: usize| {
            self.local
                .step_velocity_in_row((ly.start + yl) + lny * (lz.start + zl), x)
        };
        // The first `need` planes of this block's rows, for the block below.
        let [below, above] = self.halo.z_nb;
        let ez = if above.is_some() { need } else { 0 };
        let mut first = Vec::new();
        if below.is_some() {
            first.reserve(3 * nx * h * need);
            for zl in 0..need {
                for yl in 0..h {
                    for x in 0..nx {
                        first.extend_from_slice(&own(yl, zl, x));
                    }
                }
            }
        }
        let zh = self.comm.exchange(below, &first, above, 3 * nx * h * ez);
        // Then the first `need` rows over this block's planes and the ones just received.
        let [prev, next] = self.halo.y_nb;
        let ey = if next.is_some() { need } else { 0 };
        let mut first = Vec::new();
        if prev.is_some() {
            first.reserve(3 * nx * need * (d + ez));
            for zl in 0..d + ez {
                for yl in 0..need {
                    for x in 0..nx {
                        if zl < d {
                            first.extend_from_slice(&own(yl, zl, x));
                        } else {
                            let at = 3 * (x + nx * (yl + h * (zl - d)));
                            first.extend_from_slice(&zh[at..at + 3]);
                        }
                    }
                }
            }
        }
        let yh = self
            .comm
            .exchange(prev, &first, next, 3 * nx * ey * (d + ez));
        let (y0, z0) = (ys.start, zs.start);
        let velocity = |row: usize, x: usize| -> [f64; 3] {
            let (y, z) = (row % ny, row / ny);
            let yl = (y + ny - y0) % ny;
            let zl = (z + nz - z0) % nz;
            if yl < h && zl < d {
                own(yl, zl, x)
            } else if yl < h {
                debug_assert!(zl - d < ez, "plane {z} beyond the velocity halo");
                let at = 3 * (x + nx * (yl + h * (zl - d)));
                [zh[at], zh[at + 1], zh[at + 2]]
            } else {
                debug_assert!(
                    yl - h < ey && zl < d + ez,
                    "row {y} beyond the velocity halo"
                );
                let at = 3 * (x + nx * ((yl - h) + need * zl));
                [yh[at], yh[at + 1], yh[at + 2]]
            }
        };
        ibm::interpolate_starting_in(grid, k, positions, [ys, zs], velocity, out)
    }
}
