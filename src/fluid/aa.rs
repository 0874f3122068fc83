//! The AA streaming pattern: one lattice, updated in place (Bailey, Myre, Walsh, Lilja & Saar
//! 2009, "Accelerating lattice Boltzmann fluid flow simulations using graphics processors",
//! ICPP'09; the name and the CPU analysis: Wittmann, Zeiser, Hager & Wellein 2013, Comput.
//! Math. Appl. 65 924).
//!
//! **Why AA and not the esoteric twist** (Geier & Schönherr 2017). Both need one lattice and
//! move 2·19 values per cell and step with no write-allocate. In the structure-of-arrays rows of
//! this solver AA is the better fit: every second step is purely local (aligned vector loads and
//! stores, no neighbour, no periodic wrap), and the other one has exactly the access pattern of
//! the two-lattice pull kernel with its stores redirected to the slots it loaded from, so the
//! two patterns share one kernel and the same per-cell arithmetic. The esoteric twist keeps
//! the directions with a positive component at the neighbour in that direction, so every step
//! reads and writes some of them at x + 1 (unaligned accesses and wrap fix-ups in every step)
//! and rows at y + 1, z + 1, in exchange for a single step shape, which the row kernel does not
//! need.
//!
//! **Layouts.** Slot (i, x) is element x of direction array i. The *canonical* layout is the
//! one of the two-lattice scheme: slot (i, x) holds the post-collision population f*_i(x).
//!
//! * From the canonical layout the *neighbour step* reads, for every direction i, the arriving
//!   population f*_i(x − c_i) from slot (i, x − c_i), collides, and writes each new f*_i(x) to
//!   slot (ī, x + c_i): the slot that the opposite direction was read from, so every cell reads
//!   and writes the same 19 slots and the cells can be updated in any order (in parallel too).
//!   The lattice is then *swapped*: slot (ī, y) holds f*_i(y − c_i), the population arriving
//!   at y in direction i.
//! * From the swapped layout the *local step* reads f_i from the cell's own slot (ī, x),
//!   collides, and writes f*_i(x) to slot (i, x): canonical again.
//!
//! So the layout alternates with every step, independently of the step counter (a checkpoint
//! is always restored canonical). After an even number of AA steps since the last canonical
//! state the arrays hold exactly what two lattices hold.
//!
//! **Walls.** A population arriving at x through a wall in direction i is f*_ī(x) + 6 w_i
//! (c_i·u_w). The neighbour step reads f*_ī(x) from the cell's own slot (ī, x) (canonical), and
//! stores the new f*_ī(x), which leaves into the wall, back into that same slot (ī, x) rather
//! than beyond the wall; the local step reads slot (ī, x) for every direction anyway. So in both
//! steps the bounce-back source is slot (ī, x) of the cell itself, Ladd's term is added when it
//! is read (exactly as with two lattices, so f32 rounds identically), and the momentum exchange
//! is summed in the same order: the wall stress of every step is bitwise the two-lattice one.
//!
//! **Observables.** In the swapped layout the canonical f*_k(x) is found at slot (k̄, x + c_k),
//! or at slot (k, x) if x + c_k is beyond a wall (`Fluid::slot`); populations, velocity,
//! density and `set_populations` go through that mapping cell by cell, mass, momentum,
//! max_speed, fields and export a whole row at a time (`Fluid::canonical_row`), so they all
//! see the canonical state after any number of steps. The step velocity kept for the immersed
//! boundary is written by the collision, as with two lattices.
//!
//! **Row padding.** The local step computes whole cache lines, the padding lanes of a row
//! included, and gives them no force; nothing else writes the padding in this pattern, so it
//! stays exactly at rest (zero) and the kernel needs no lane gather there.
//!
//! **Traffic.** Each step loads and stores the 19 slots of every cell once, in cache lines that
//! were just read: 2·19 values per cell, no write-allocate and no streaming stores needed, and
//! only 19 memory streams (two lattices: 19 read + 19 write streams).

use super::{copy_row, gather_shifted, wrap_x, Fluid, Storage};
use crate::lattice::{C, OPP, Q};

impl<S: Storage> Fluid<S> {
    /// Position in the population arrays of the canonical post-collision population f*_k of
    /// cell (x, y, z), in the current layout (see the module documentation).
    #[inline]
    pub(super) fn slot(&self, k: usize, x: usize, y: usize, z: usize) -> usize {
        let (nx, ny, nz, pitch) = (self.nx, self.ny, self.nz, self.pitch);
        if self.swapped {
            let zt = z as isize + C[k][2] as isize;
            let through_wall = self.wall_of(zt).is_some();
            if !through_wall {
                let xt = wrap_x(x, -C[k][0], nx);
                let yt = wrap_x(y, -C[k][1], ny);
                let zt = zt.rem_euclid(nz as isize) as usize;
                return OPP[k] * self.stride + pitch * (yt + ny * zt) + xt;
            }
        }
        k * self.stride + pitch * (y + ny * z) + x
    }

    /// The canonical post-collision populations of row (y, z) in `buf`, direction after
    /// direction (Q · nx values): in the swapped layout f*_k of the row is row (y + c_y,
    /// z + c_z) of direction k̄ shifted by c_x, or, through a wall, row (y, z) of direction k.
    pub(super) fn canonical_row(&self, y: usize, z: usize, buf: &mut [f64]) {
        let (nx, ny, nz, pitch) = (self.nx, self.ny, self.nz, self.pitch);
        for k in 0..Q {
            let out = &mut buf[k * nx..(k + 1) * nx];
            let zt = z as isize + C[k][2] as isize;
            let through_wall = self.wall_of(zt).is_some();
            if !self.swapped || through_wall {
                let start = k * self.stride + pitch * (y + ny * z);
                copy_row(out, &self.f[start..start + nx]);
            } else {
                let yt = wrap_x(y, -C[k][1], ny);
                let zt = zt.rem_euclid(nz as isize) as usize;
                let start = OPP[k] * self.stride + pitch * (yt + ny * zt);
                // out[x] = row[(x + c_x) mod nx].
                gather_shifted(out, &self.f[start..start + nx], nx, -C[k][0]);
            }
        }
    }

    /// [`Self::slot`] of all 19 directions of the cell with dense index `idx`.
    #[inline]
    pub(super) fn slots(&self, idx: usize) -> [usize; Q] {
        let row = idx / self.nx;
        let (x, y, z) = (idx - row * self.nx, row % self.ny, row / self.ny);
        std::array::from_fn(|k| self.slot(k, x, y, z))
    }
}
