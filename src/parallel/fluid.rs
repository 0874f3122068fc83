//! The fluid of one rank of a distributed run: a y-slab of the global lattice
//! ([`super::YSlabs`]) with one halo row on each side, behind the same [`FluidSolver`] trait as
//! the serial fluid, so the run loop, the outputs and the stability checks are the serial ones.
//!
//! **Step.** The slab is an ordinary [`Fluid`] of nx × (rows + 2) × nz, periodic in y inside
//! itself, streamed with two lattices (pull). Before each step the halo rows receive the
//! neighbours' edge rows — only the five directions with c_y = +1 into the lower halo and the
//! five with c_y = −1 into the upper one, which is all the interior pulls from there — so every
//! interior cell gathers exactly the populations it would in the serial lattice and does the
//! same arithmetic: the populations are bitwise those of a serial run, with either streaming
//! pattern (the AA pattern is bitwise equal to two lattices). The halo rows themselves are
//! computed from wrapped data and never read before the next exchange overwrites them.
//!
//! **Observables.** Row records of the interior rows ([`crate::fluid::stats`]) and per-row wall
//! exchanges are gathered and combined in global row order, exactly as the serial fluid
//! combines its own rows: mass, momentum, extremes and wall stresses are bitwise the serial
//! ones on every rank. Fields and populations are gathered in the global layout (checkpoints
//! are the serial format, so they resume on any number of ranks).
//!
//! Every method that returns a global quantity is collective: all ranks call it in the same
//! order, as the run loop does.

use super::{Comm, YSlabs};
use crate::config::KernelKind;
use crate::fluid::{
    sum_wall_rows, FieldStats, Fluid, ForceField, RowStats, Storage, WallExchange, ZBoundary,
};
use crate::ibm::{self, Grid};
use crate::lattice::{C, Q};
use crate::sim::FluidSolver;
use std::sync::Arc;

/// Halo rows on each side of a slab.
const HALO: usize = 1;

/// A y-slab of the lattice on one rank.
pub struct DistributedFluid<S: Storage> {
    local: Fluid<S>,
    comm: Arc<dyn Comm>,
    size: [usize; 3],
    slabs: YSlabs,
    /// Directions pulled from the row below (c_y = +1) and above (c_y = −1).
    up: Vec<usize>,
    down: Vec<usize>,
    /// Time spent in the halo exchange and bytes sent, since construction.
    halo_seconds: f64,
    halo_bytes: u64,
}

impl<S: Storage> DistributedFluid<S> {
    /// This rank's slab of an nx × ny × nz lattice at rest.
    pub fn new(
        comm: Arc<dyn Comm>,
        size: [usize; 3],
        tau: f64,
        boundary: ZBoundary,
    ) -> Result<Self, String> {
        let slabs = YSlabs::new(size[1], comm.size())?;
        let rows = slabs.rows(comm.rank()).len();
        let local = Fluid::new([size[0], rows + 2 * HALO, size[2]], tau, boundary);
        Ok(Self {
            local,
            comm,
            size,
            slabs,
            up: (0..Q).filter(|&i| C[i][1] == 1).collect(),
            down: (0..Q).filter(|&i| C[i][1] == -1).collect(),
            halo_seconds: 0.0,
            halo_bytes: 0,
        })
    }

    /// The global rows y of this rank.
    pub fn rows(&self) -> std::ops::Range<usize> {
        self.slabs.rows(self.comm.rank())
    }

    /// The local rows (of the slab's own lattice) holding the interior.
    fn interior(&self) -> std::ops::Range<usize> {
        HALO..HALO + self.rows().len()
    }

    /// Seconds spent in the halo exchange and bytes this rank sent in it, since construction.
    pub fn halo_cost(&self) -> (f64, u64) {
        (self.halo_seconds, self.halo_bytes)
    }

    /// Fills the halo rows from the neighbours' edge rows.
    fn exchange_halos(&mut self) {
        let t = std::time::Instant::now();
        let last = HALO + self.rows().len() - 1;
        let (mut to_prev, mut to_next) = (Vec::new(), Vec::new());
        self.local.y_plane_out(HALO, &self.down, &mut to_prev);
        self.local.y_plane_out(last, &self.up, &mut to_next);
        let (from_prev, from_next) = self.comm.ring_exchange(&to_prev, &to_next);
        self.local.y_plane_in(HALO - 1, &self.up, &from_prev);
        self.local.y_plane_in(last + 1, &self.down, &from_next);
        self.halo_seconds += t.elapsed().as_secs_f64();
        // On the wire: the storage precision (f32 runs could send half of this).
        self.halo_bytes += (8 * (to_prev.len() + to_next.len())) as u64;
    }

    /// Each rank's interior row records, gathered, in global row order.
    fn global_rows(&self) -> Vec<RowStats> {
        let [_, ny, nz] = self.size;
        let lny = self.local.size()[1];
        // Rows of the slab lattice in (z, y) order: contiguous runs of the interior per plane.
        let mut buf = Vec::with_capacity(nz * self.rows().len() * RowStats::LEN);
        for z in 0..nz {
            let r0 = HALO + lny * z;
            for s in self.local.row_stats(r0..r0 + self.rows().len()) {
                s.to_f64s(&mut buf);
            }
        }
        let all = self.comm.all_gather(&buf);
        let mut out = Vec::with_capacity(ny * nz);
        for z in 0..nz {
            for y in 0..ny {
                let r = self.slabs.owner(y);
                let rows = self.slabs.rows(r);
                let k = (y - rows.start) + rows.len() * z;
                out.push(RowStats::from_f64s(
                    &all[r][k * RowStats::LEN..(k + 1) * RowStats::LEN],
                ));
            }
        }
        out
    }

    /// The wall exchanges of every row y, gathered in global order.
    fn global_wall_rows(&self) -> Vec<WallExchange> {
        let mut buf = Vec::new();
        for w in &self.local.wall_rows()[self.interior()] {
            buf.extend_from_slice(&w.bottom);
            buf.extend_from_slice(&w.top);
        }
        self.comm
            .all_gather(&buf)
            .iter()
            .flat_map(|v| {
                v.chunks_exact(6)
                    .map(|c| WallExchange {
                        bottom: [c[0], c[1], c[2]],
                        top: [c[3], c[4], c[5]],
                    })
                    .collect::<Vec<_>>()
            })
            .collect()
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
        // The slab's own field: uniform body forces apply as they are. Spreading membrane
        // forces onto a slab is not implemented (capsule runs refuse several ranks).
        &mut self.local.force
    }
    fn init_couette(&mut self, shear_rate: f64) {
        self.local.init_couette(shear_rate)
    }
    fn init_rest(&mut self) {
        self.local.init_rest()
    }
    fn init_uniform(&mut self, u: [f64; 3]) {
        self.local.init_uniform(u)
    }
    fn stats(&self) -> FieldStats {
        FieldStats::combine(self.size[0], &self.global_rows())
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
        let (rho, u) = self.local.fields_of_rows(self.interior());
        let mut buf = Vec::with_capacity(4 * rho.len());
        for (r, v) in rho.iter().zip(&u) {
            buf.extend_from_slice(&[*r, v[0], v[1], v[2]]);
        }
        let all = self.comm.all_gather(&buf);
        let mut rho = vec![0.0; nx * ny * nz];
        let mut u = vec![[0.0; 3]; nx * ny * nz];
        for (r, part) in all.iter().enumerate() {
            let rows = self.slabs.rows(r);
            for (k, c) in part.chunks_exact(4).enumerate() {
                let (x, row) = (k % nx, k / nx);
                let (yl, z) = (row % rows.len(), row / rows.len());
                let idx = x + nx * (rows.start + yl + ny * z);
                rho[idx] = c[0];
                u[idx] = [c[1], c[2], c[3]];
            }
        }
        (rho, u)
    }
    fn piece_fields(&self) -> ([usize; 2], Vec<f64>, Vec<[f64; 3]>) {
        let [nx, ny, nz] = self.size;
        let rows = self.rows();
        let h = rows.len();
        let (rho, u) = self.local.fields_of_rows(self.interior());
        // The next slab's first row, so that the pieces share their boundary points (the last
        // slab ends at ny − 1: the periodic image of row 0 is not part of the whole extent).
        let first: Vec<f64> = (0..nz)
            .flat_map(|z| (0..nx).map(move |x| x + nx * h * z))
            .flat_map(|k| [rho[k], u[k][0], u[k][1], u[k][2]])
            .collect();
        // Only the previous rank needs it: nothing travels the other way.
        let (_, next) = self.comm.ring_exchange(&first, &[]);
        if rows.end == ny {
            return ([rows.start, rows.end - 1], rho, u);
        }
        let mut r2 = Vec::with_capacity(nx * (h + 1) * nz);
        let mut u2 = Vec::with_capacity(nx * (h + 1) * nz);
        for z in 0..nz {
            let k = nx * h * z;
            r2.extend_from_slice(&rho[k..k + nx * h]);
            u2.extend_from_slice(&u[k..k + nx * h]);
            for c in next[4 * nx * z..4 * nx * (z + 1)].chunks_exact(4) {
                r2.push(c[0]);
                u2.push([c[1], c[2], c[3]]);
            }
        }
        ([rows.start, rows.end], r2, u2)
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
        let slab = self.local.export_rows(self.interior());
        let Some(parts) = self.comm.gather_bytes(&slab) else {
            return Vec::new();
        };
        let row = nx * S::BYTES;
        let mut out = vec![0u8; Q * nx * ny * nz * S::BYTES];
        for (r, part) in parts.iter().enumerate() {
            let rows = self.slabs.rows(r);
            for (k, chunk) in part.chunks_exact(row).enumerate() {
                // Slab order (direction, z, y, x).
                let yl = k % rows.len();
                let z = (k / rows.len()) % nz;
                let i = k / (rows.len() * nz);
                let g = (rows.start + yl) + ny * (z + nz * i);
                out[g * row..(g + 1) * row].copy_from_slice(chunk);
            }
        }
        out
    }
    /// Takes this rank's slab out of the global populations (every rank reads the checkpoint).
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
        let rows = self.rows();
        let mut slab = Vec::with_capacity(Q * nz * rows.len() * row);
        for i in 0..Q {
            for z in 0..nz {
                for y in rows.clone() {
                    let g = y + ny * (z + nz * i);
                    slab.extend_from_slice(&bytes[g * row..(g + 1) * row]);
                }
            }
        }
        self.local.import_rows(self.interior(), &slab)?;
        self.local.set_steps(steps);
        Ok(())
    }
    fn keep_step_velocity(&mut self, on: bool) {
        self.local.keep_step_velocity(on)
    }
    /// Spreads onto the slab's own rows, each cell summing in the serial order
    /// ([`ibm::spread_window`]); every rank is given all the nodes.
    fn spread(
        &mut self,
        buf: &mut ibm::SpreadBuffers,
        grid: &Grid,
        k: KernelKind,
        positions: &[[f64; 3]],
        forces: &[[f64; 3]],
    ) {
        let window = ibm::RowWindow {
            rows: self.rows(),
            offset: HALO,
            field_ny: self.local.size()[1],
        };
        self.local.force.clear_lazily();
        ibm::spread_window(
            buf,
            grid,
            k,
            positions,
            forces,
            &mut self.local.force,
            &window,
        );
        self.local.force.settle();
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
    fn own_rows(&self) -> std::ops::Range<usize> {
        self.rows()
    }
    /// The nodes whose stencil starts in this slab, from its own step velocities and those of
    /// the next slab's first w − 1 rows (received in a ring exchange). Collective.
    fn interpolate_own(
        &self,
        grid: &Grid,
        k: KernelKind,
        positions: &[[f64; 3]],
        out: &mut [[f64; 3]],
    ) -> Vec<usize> {
        let [nx, ny, nz] = self.size;
        let rows = self.rows();
        let need = k.width() - 1;
        assert!(
            rows.len() >= need,
            "a slab of {} rows is thinner than the {k:?} kernel's reach ({need} rows)",
            rows.len()
        );
        let lny = self.local.size()[1];
        let local_row = |y: usize, z: usize| (y - rows.start + HALO) + lny * z;
        // The first `need` rows of this slab, for the previous rank.
        let mut first = Vec::with_capacity(3 * nx * need * nz);
        for z in 0..nz {
            for y in rows.start..rows.start + need {
                for x in 0..nx {
                    first.extend_from_slice(&self.local.step_velocity_in_row(local_row(y, z), x));
                }
            }
        }
        // Only the previous rank needs it: nothing travels the other way.
        let (_, above) = self.comm.ring_exchange(&first, &[]);
        let velocity = |row: usize, x: usize| -> [f64; 3] {
            let (y, z) = (row % ny, row / ny);
            if rows.contains(&y) {
                self.local.step_velocity_in_row(local_row(y, z), x)
            } else {
                let k = (y + ny - rows.end) % ny;
                debug_assert!(k < need, "row {y} beyond the velocity halo");
                let at = 3 * (x + nx * (k + need * z));
                [above[at], above[at + 1], above[at + 2]]
            }
        };
        ibm::interpolate_starting_in(grid, k, positions, rows.clone(), velocity, out)
    }
}
