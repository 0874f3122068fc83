//! The fluid solver as the run and the immersed boundary see it ([`FluidSolver`]): a trait
//! object, so that the storage precision is a run-time choice and a distributed fluid
//! ([`crate::parallel::DistributedFluid`]) is one more implementation of it. It sits below
//! `parallel` and `sim` in the crate's layers (docs/design.md §6a): both use it, neither owns it.

use crate::fluid::storage::Precision;
use crate::fluid::{FieldStats, Fluid, ForceField, Storage, Streaming, ZBoundary};
use crate::ibm::KernelKind;
use crate::ibm::{self, Grid};

/// What the run loop and the immersed boundary need from the fluid.
pub trait FluidSolver: Send + Sync {
    fn step(&mut self);
    /// Waits until the steps asked for have run (a device runs them asynchronously; on the
    /// host they have when `step` returns). For timing.
    fn finish(&self) {}
    fn size(&self) -> [usize; 3];
    fn cells(&self) -> usize;
    fn index(&self, x: usize, y: usize, z: usize) -> usize;
    fn force_field(&mut self) -> &mut ForceField;
    fn init_couette(&mut self, shear_rate: f64);
    fn init_rest(&mut self);
    fn init_uniform(&mut self, u: [f64; 3]);
    /// Mass, momentum, speed and density extremes in the canonical order of
    /// [`crate::fluid::stats`].
    fn stats(&self) -> FieldStats;
    fn mass(&self) -> f64;
    fn momentum(&self) -> [f64; 3];
    fn max_speed(&self) -> (f64, usize);
    fn wall_shear_stress(&self) -> (f64, f64);
    fn fields(&self) -> (Vec<f64>, Vec<[f64; 3]>);
    /// The rows y0 … y1 and planes z0 … z1 (inclusive), as [y0, y1, z0, z1], this process
    /// writes as its piece of a snapshot, with their density and velocity in (z, y, x) order:
    /// the whole lattice for a serial fluid, a block plus the first row and plane of the next
    /// ones (pieces share their boundary points) for a distributed one. Collective.
    fn piece_fields(&self) -> ([usize; 4], Vec<f64>, Vec<[f64; 3]>) {
        let (rho, u) = self.fields();
        let [_, ny, nz] = self.size();
        ([0, ny - 1, 0, nz - 1], rho, u)
    }
    fn steps(&self) -> u64;
    /// Storage precision name (`"f64"`, `"f32"`).
    fn precision(&self) -> &'static str;
    /// The exact populations as bytes ([`Fluid::export_populations`]).
    fn export_populations(&self) -> Vec<u8>;
    /// Restores them and the step counter ([`Fluid::set_raw_populations`]).
    fn import_populations(&mut self, bytes: &[u8], steps: u64) -> Result<(), String>;
    /// [`Fluid::keep_step_velocity`].
    fn keep_step_velocity(&mut self, on: bool);
    /// Sets the collision's relaxation rates ([`Fluid::set_rates`]); an error where they do
    /// not fit this fluid's τ.
    fn set_rates(&mut self, rates: crate::lattice::Rates) -> Result<(), String>;
    /// The rows and planes of the lattice that this process's force field holds, and where
    /// ([`ibm::RowWindow`]): the whole lattice for a serial fluid, the block and its halo
    /// offsets for a distributed one.
    fn force_window(&self, grid: &Grid) -> ibm::RowWindow {
        ibm::RowWindow::whole(grid)
    }
    /// Clears the force field (to its uniform part) and spreads nodal forces onto the rows of
    /// [`FluidSolver::force_window`] ([`ibm::spread_afresh`]; a distributed fluid onto its own
    /// rows only, each cell summing in the serial order).
    fn spread(
        &mut self,
        buf: &mut ibm::SpreadBuffers,
        grid: &Grid,
        k: KernelKind,
        positions: &[[f64; 3]],
        forces: &[[f64; 3]],
    ) {
        let window = self.force_window(grid);
        ibm::spread_afresh(buf, grid, k, positions, forces, self.force_field(), &window);
    }
    /// One step whose active force rows (marked by [`ForceField::plan_rows`]) are filled by
    /// `src` ([`crate::ibm::FusedSpread`]). By default the rows are filled first and the step
    /// follows; the serial fluid fills each row inside its sweep, just before colliding it
    /// ([`Fluid::step_filling`]). The same field and step either way.
    fn step_filling(&mut self, src: &dyn crate::fluid::RowForces) {
        let ny = self.size()[1];
        self.force_field().fill_active_rows(ny, src);
        self.step();
    }
    /// The velocity of the last step interpolated to `positions` ([`ibm::interpolate`] over
    /// [`Fluid::step_velocity`]).
    fn interpolate(&self, grid: &Grid, k: KernelKind, positions: &[[f64; 3]], out: &mut [[f64; 3]]);
    /// The lattice rows y and planes z this process holds, as [rows, planes]: all of them for a
    /// serial fluid, the block of one rank for a distributed one.
    fn own_block(&self) -> [std::ops::Range<usize>; 2] {
        let [_, ny, nz] = self.size();
        [0..ny, 0..nz]
    }
    /// How a distributed fluid is split between ranks (`None` for a serial fluid).
    fn blocks(&self) -> Option<crate::fluid::decomposition::Blocks> {
        None
    }
    /// Interpolates only the nodes whose stencil starts in [`FluidSolver::own_block`], exactly
    /// as [`FluidSolver::interpolate`] does, and returns their indices (ascending); the other
    /// entries of `out` are left as they are. Collective (the velocity halo), but nothing is
    /// gathered: the capsules owned by ranks (`crate::sim::coupled::distributed`) send the velocities
    /// to the nodes' owners themselves.
    fn interpolate_own(
        &self,
        grid: &Grid,
        k: KernelKind,
        positions: &[[f64; 3]],
        out: &mut [[f64; 3]],
    ) -> Vec<usize> {
        self.interpolate(grid, k, positions, out);
        (0..positions.len()).collect()
    }
}

impl<S: Storage> FluidSolver for Fluid<S> {
    fn step(&mut self) {
        Fluid::step(self)
    }
    fn step_filling(&mut self, src: &dyn crate::fluid::RowForces) {
        Fluid::step_filling(self, src)
    }
    fn size(&self) -> [usize; 3] {
        Fluid::size(self)
    }
    fn cells(&self) -> usize {
        Fluid::cells(self)
    }
    fn index(&self, x: usize, y: usize, z: usize) -> usize {
        Fluid::index(self, x, y, z)
    }
    fn force_field(&mut self) -> &mut ForceField {
        &mut self.force
    }
    fn init_couette(&mut self, shear_rate: f64) {
        Fluid::init_couette(self, shear_rate)
    }
    fn init_rest(&mut self) {
        Fluid::init_rest(self)
    }
    fn init_uniform(&mut self, u: [f64; 3]) {
        Fluid::init_uniform(self, u)
    }
    fn stats(&self) -> FieldStats {
        Fluid::stats(self)
    }
    fn mass(&self) -> f64 {
        Fluid::mass(self)
    }
    fn momentum(&self) -> [f64; 3] {
        Fluid::momentum(self)
    }
    fn max_speed(&self) -> (f64, usize) {
        Fluid::max_speed(self)
    }
    fn wall_shear_stress(&self) -> (f64, f64) {
        Fluid::wall_shear_stress(self)
    }
    fn fields(&self) -> (Vec<f64>, Vec<[f64; 3]>) {
        Fluid::fields(self)
    }
    fn steps(&self) -> u64 {
        Fluid::steps(self)
    }
    fn precision(&self) -> &'static str {
        S::NAME
    }
    fn export_populations(&self) -> Vec<u8> {
        Fluid::export_populations(self)
    }
    fn import_populations(&mut self, bytes: &[u8], steps: u64) -> Result<(), String> {
        Fluid::set_raw_populations(self, bytes, steps)
    }
    fn keep_step_velocity(&mut self, on: bool) {
        Fluid::keep_step_velocity(self, on)
    }
    fn set_rates(&mut self, rates: crate::lattice::Rates) -> Result<(), String> {
        Fluid::set_rates(self, rates)
    }
    fn interpolate(
        &self,
        grid: &Grid,
        k: KernelKind,
        positions: &[[f64; 3]],
        out: &mut [[f64; 3]],
    ) {
        ibm::interpolate_rows(grid, k, positions, crate::fluid::StepVelocity(self), out)
    }
}

/// A fluid with the requested storage precision (two-lattice streaming).
pub fn new_fluid(
    p: Precision,
    size: [usize; 3],
    tau: f64,
    boundary: ZBoundary,
) -> Box<dyn FluidSolver> {
    new_fluid_with(p, Streaming::TwoLattice, size, tau, boundary)
}

/// A fluid with the requested storage precision and streaming pattern.
pub fn new_fluid_with(
    p: Precision,
    streaming: Streaming,
    size: [usize; 3],
    tau: f64,
    boundary: ZBoundary,
) -> Box<dyn FluidSolver> {
    match p {
        Precision::F64 => Box::new(Fluid::<f64>::with_streaming(size, tau, boundary, streaming)),
        Precision::F32 => Box::new(Fluid::<f32>::with_streaming(size, tau, boundary, streaming)),
    }
}
