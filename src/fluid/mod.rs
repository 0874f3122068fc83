//! The fluid: D3Q19 BGK lattice Boltzmann with Guo forcing, periodic in x and y, bounded in z
//! by half-way bounce-back walls moving tangentially (Ladd 1994), or periodic in z.
//! docs/design.md §2; the paper's §2.1.
//!
//! **Scheme.** Two streaming patterns ([`Streaming`]), fused with the collision and giving the
//! same numbers (bitwise, see `tests.rs`):
//!
//! * *Two lattices, pull* (the default): for every cell the 19 post-collision populations of the
//!   neighbours x − c_i are gathered (this is where the periodic wrap and the wall links are
//!   resolved, so the collision loop has no per-cell branch), collided with the cell's force
//!   density, and stored at the cell in the second lattice. The arrays always hold
//!   *post-collision* populations f*, which is what bounce-back needs: a population pulled from
//!   beyond a wall is the opposite population f*_ī of the same cell,
//!   f_i(x, t+1) = f*_ī(x, t) + 6 w_i ρ0 (c_i·u_w).
//! * *AA pattern* (Bailey, Myre, Walsh, Lilja & Saar 2009, "Accelerating lattice Boltzmann fluid
//!   flow simulations using graphics processors", ICPP'09), in place in one lattice; see
//!   [`aa`] for the two alternating steps and how walls, observables and checkpoints see the
//!   canonical f* whatever the parity.
//!
//! **Velocity.** The physical velocity of a step, u = (Σ c_i f_i + F/2)/ρ with the pre-collision
//! f, equals (Σ c_i f*_i − F/2)/ρ because the Guo collision adds exactly F to the momentum;
//! [`Fluid::velocity`] evaluates the latter at any cell from the stored f* and the force still
//! in the field, as the immersed boundary needs after the step.
//!
//! **Storage.** Shifted populations f_i − w_i (see [`crate::lattice`]) in f64 or f32
//! ([`Storage`]); one array per direction (structure of arrays), padded so that the 19 arrays
//! never sit a multiple of 4 KiB apart.

// Lane-wise loops over fixed-size arrays read best with an index.
#![allow(clippy::needless_range_loop)]

pub mod aa;
pub mod decomposition;
pub mod force;
pub mod stats;
pub mod storage;

use crate::lattice::{self, Num, C, CF, OPP, Q, W};
pub use force::{ForceField, RowForces, SpreadRecords};
use rayon::prelude::*;
pub use stats::{FieldStats, RowStats};
pub use storage::Storage;
use storage::{stream_fence, AlignedBuf, RowLane};

/// What bounds the domain in z.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ZBoundary {
    /// Half-way bounce-back walls at z = −½ and z = Nz − ½ moving with the given (tangential)
    /// velocities.
    Walls { bottom: [f64; 3], top: [f64; 3] },
    /// Periodic in z as in x and y.
    Periodic,
}

/// Momentum the fluid gave each wall during the last step (lattice units, summed over links).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct WallExchange {
    pub bottom: [f64; 3],
    pub top: [f64; 3],
}

/// How the populations move from one step to the next. Both give the same results; they differ
/// in memory (two lattices or one) and in the traffic per cell and step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Streaming {
    /// Pull from a second lattice (written with streaming stores where the CPU has them).
    #[default]
    TwoLattice,
    /// The AA pattern in place in one lattice ([`aa`]).
    Aa,
}

impl Streaming {
    /// The name used in configurations and reports (`"two-lattice"`, `"aa"`).
    pub fn name(self) -> &'static str {
        match self {
            Streaming::TwoLattice => "two-lattice",
            Streaming::Aa => "aa",
        }
    }
}

/// Lanes of the collision loop: 8 f64 fill one AVX-512 register.
const LANES: usize = 8;

/// What one step's kernels read and write ([`Fluid::step`]): pull from `f` into `g` (two
/// lattices), or one of the two AA steps in place ([`aa`]).
const PULL: u8 = 0;
/// AA step from the canonical layout: pull from the neighbours, push back to them, swapped.
const AA_NEIGHBOUR: u8 = 1;
/// AA step from the swapped layout: read and write the cell's own slots only.
const AA_LOCAL: u8 = 2;

/// The lattice-Boltzmann fluid with populations stored as `S`.
pub struct Fluid<S: Storage> {
    nx: usize,
    ny: usize,
    nz: usize,
    /// Row length in memory: nx rounded up to whole LANES blocks, so every row is aligned and
    /// written with whole cache lines. The padding cells are computed (as copies of the row's
    /// last cell) but never read by a neighbour.
    pitch: usize,
    stride: usize,
    tau: f64,
    /// The collision's relaxation rates (BGK unless [`Self::set_rates`] says otherwise).
    rates: lattice::Rates,
    boundary: ZBoundary,
    /// The wall velocity at the bottom (z = −½) and top (z = Nz − ½) sides, `None` where that
    /// side is periodic: both for [`ZBoundary::Periodic`], one or both for a block of a
    /// distributed run whose side faces a halo ([`Self::open_z_sides`]).
    walls: [Option<[f64; 3]>; 2],
    streaming: Streaming,
    /// AA only: the populations are in the swapped layout (after an odd number of AA steps
    /// since the last canonical state, [`aa`]); always false for two lattices.
    swapped: bool,
    f: AlignedBuf<S>,
    /// The second lattice (empty for the AA pattern).
    g: AlignedBuf<S>,
    /// The force density applied in the next step (and kept after it, for [`Fluid::velocity`]).
    pub force: ForceField,
    steps: u64,
    /// The wall exchange of the last step per row y ([`Self::wall_rows`]).
    wall_rows: Vec<WallExchange>,
    /// The velocity u of the last step in the cells of forced rows, as the collision computed
    /// it (dense index, the three components of a cell together: one cache line serves the
    /// interpolation of a stencil row), when kept ([`Fluid::keep_step_velocity`]).
    step_u: Option<Vec<[f64; 3]>>,
    /// The step count at which `step_u` was written (u64::MAX: never).
    step_u_at: u64,
}

/// The velocity of the last step of a fluid, as the immersed boundary interpolates it
/// ([`Fluid::step_velocity_in_row`]), with prefetching (its `VelocityRows` is in
/// [`crate::ibm`], the layer that reads it).
pub struct StepVelocity<'a, S: Storage>(pub &'a Fluid<S>);

/// Raw pointer that may be shared by the plane tasks: each task writes disjoint cells.
#[derive(Clone, Copy)]
struct SharedMut<S>(*mut S);
unsafe impl<S> Send for SharedMut<S> {}
unsafe impl<S> Sync for SharedMut<S> {}

impl<S: Storage> Fluid<S> {
    /// A fluid at rest (ρ = 1, u = 0) on an nx × ny × nz lattice with relaxation time τ,
    /// streamed with two lattices.
    pub fn new(size: [usize; 3], tau: f64, boundary: ZBoundary) -> Self {
        Self::with_streaming(size, tau, boundary, Streaming::TwoLattice)
    }

    /// [`Self::new`] with the given streaming pattern.
    pub fn with_streaming(
        size: [usize; 3],
        tau: f64,
        boundary: ZBoundary,
        streaming: Streaming,
    ) -> Self {
        let [nx, ny, nz] = size;
        assert!(nx > 0 && ny > 0 && nz > 0, "lattice size must be positive");
        assert!(tau > 0.5, "tau must exceed 1/2");
        // Whole cache lines per row: 8 f64 or 16 f32 (one kernel block either way).
        let line = 64 / std::mem::size_of::<S>();
        let pitch = nx.div_ceil(line) * line;
        let n = pitch * ny * nz;
        // Round each array up to 64 bytes and add 192 bytes, so array i starts i·192 bytes
        // (mod 4 KiB) after array 0: 19·192 < 4096, no two arrays alias in the L1 sets.
        let per_line = 64 / std::mem::size_of::<S>();
        let stride = n.div_ceil(per_line) * per_line + 3 * per_line;
        Self {
            nx,
            ny,
            nz,
            pitch,
            stride,
            tau,
            rates: lattice::Rates::bgk(tau),
            boundary,
            walls: match boundary {
                ZBoundary::Walls { bottom, top } => [Some(bottom), Some(top)],
                ZBoundary::Periodic => [None, None],
            },
            streaming,
            swapped: false,
            f: AlignedBuf::new(Q * stride),
            g: AlignedBuf::new(match streaming {
                Streaming::TwoLattice => Q * stride,
                Streaming::Aa => 0,
            }),
            force: ForceField::new(nx, ny, nz),
            steps: 0,
            wall_rows: vec![WallExchange::default(); ny],
            step_u: None,
            step_u_at: u64::MAX,
        }
    }

    /// Sets the collision's relaxation rates ([`lattice::Rates`]; BGK at τ by default); an
    /// error where they do not fit (ω⁺ must be this fluid's 1/τ: τ alone sets the viscosity).
    pub fn set_rates(&mut self, rates: lattice::Rates) -> Result<(), String> {
        rates.check(self.tau)?;
        self.rates = rates;
        Ok(())
    }

    /// Keep (or stop keeping) the velocity of each step in the forced rows, as the collision
    /// computed it: what the immersed boundary interpolates ([`Self::step_velocity`]) without
    /// reading the 19 populations of every stencil cell again. Costs 24 bytes per cell of
    /// memory and 24 bytes of writes per forced cell and step.
    pub fn keep_step_velocity(&mut self, on: bool) {
        self.step_u = on.then(|| vec![[0.0; 3]; self.cells()]);
        self.step_u_at = u64::MAX;
    }

    /// The velocity of the last step at cell `idx`: the kept value in a forced row, else
    /// [`Self::velocity`] (equal to it up to rounding: both are u = (Σ c f + F/2)/ρ of the
    /// step, docs/design.md §2).
    #[inline]
    pub fn step_velocity(&self, idx: usize) -> [f64; 3] {
        self.step_velocity_in_row(idx / self.nx, idx % self.nx)
    }

    /// [`Self::step_velocity`] of cell x of row `row` (= y + ny z).
    #[inline(always)]
    pub fn step_velocity_in_row(&self, row: usize, x: usize) -> [f64; 3] {
        let idx = row * self.nx + x;
        match &self.step_u {
            Some(u) if self.step_u_at == self.steps && self.force.row_active(row) => u[idx],
            _ => self.velocity_cold(idx),
        }
    }

    /// Asks the cache for the kept step velocity of cell x of row `row` (nothing if none is
    /// kept).
    #[inline(always)]
    pub fn prefetch_step_velocity(&self, row: usize, x: usize) {
        if let Some(u) = &self.step_u {
            force::prefetch_cells(u, row * self.nx + x);
        }
    }

    /// [`Self::velocity`] off the hot path of the interpolation (rows without force).
    #[cold]
    #[inline(never)]
    fn velocity_cold(&self, idx: usize) -> [f64; 3] {
        self.velocity(idx)
    }

    pub fn size(&self) -> [usize; 3] {
        [self.nx, self.ny, self.nz]
    }
    pub fn cells(&self) -> usize {
        self.nx * self.ny * self.nz
    }
    pub fn tau(&self) -> f64 {
        self.tau
    }
    pub fn boundary(&self) -> ZBoundary {
        self.boundary
    }

    /// Makes the bottom and/or top side periodic within this lattice, for a block of a
    /// distributed run whose plane beyond that side is a halo filled by a neighbour before
    /// each step ([`crate::parallel`]): the halo plane itself is then computed from wrapped
    /// data and never read before the next exchange overwrites it.
    pub fn open_z_sides(&mut self, bottom: bool, top: bool) {
        if bottom {
            self.walls[0] = None;
        }
        if top {
            self.walls[1] = None;
        }
    }
    pub fn streaming(&self) -> Streaming {
        self.streaming
    }
    /// Steps taken since construction (or since the state was restored).
    pub fn steps(&self) -> u64 {
        self.steps
    }
    /// Momentum the fluid transferred to the walls in the last step: the per-row exchanges
    /// summed in row order ([`sum_wall_rows`]).
    pub fn wall_exchange(&self) -> WallExchange {
        sum_wall_rows(&self.wall_rows)
    }

    /// Linear index of cell (x, y, z).
    #[inline]
    pub fn index(&self, x: usize, y: usize, z: usize) -> usize {
        x + self.nx * (y + self.ny * z)
    }

    /// Position in the population arrays of cell `idx` (the dense index of [`Self::index`]).
    #[inline]
    fn mem(&self, idx: usize) -> usize {
        let row = idx / self.nx;
        row * self.pitch + (idx - row * self.nx)
    }

    /// Shifted post-collision populations of one cell (the canonical f*, whatever the AA
    /// parity).
    #[inline]
    pub fn populations(&self, idx: usize) -> [f64; Q] {
        let mut f = [0.0; Q];
        if self.swapped {
            let slots = self.slots(idx);
            for (v, &s) in f.iter_mut().zip(&slots) {
                *v = self.f[s].load();
            }
        } else {
            let m = self.mem(idx);
            for (i, v) in f.iter_mut().enumerate() {
                *v = self.f[i * self.stride + m].load();
            }
        }
        f
    }

    /// Overwrites the shifted post-collision populations of one cell.
    pub fn set_populations(&mut self, idx: usize, f: &[f64; Q]) {
        if self.swapped {
            let slots = self.slots(idx);
            for (v, &s) in f.iter().zip(&slots) {
                self.f[s] = S::store(*v);
            }
        } else {
            let m = self.mem(idx);
            for (i, v) in f.iter().enumerate() {
                self.f[i * self.stride + m] = S::store(*v);
            }
        }
        self.step_u_at = u64::MAX;
    }

    /// Sets every cell to the fully developed simple shear u_x = γ̇ (z − z_mid) with
    /// z_mid = (Nz − 1)/2 (equilibrium plus first-order non-equilibrium part), which is the exact
    /// steady state between walls at ∓γ̇ Nz/2.
    pub fn init_couette(&mut self, shear_rate: f64) {
        let zmid = 0.5 * (self.nz as f64 - 1.0);
        for z in 0..self.nz {
            let fz = lattice::couette_post_collision(
                shear_rate * (z as f64 - zmid),
                shear_rate,
                self.tau,
            );
            for y in 0..self.ny {
                for x in 0..self.nx {
                    let idx = self.index(x, y, z);
                    self.set_populations(idx, &fz);
                }
            }
        }
    }

    /// Sets every cell to the equilibrium of a uniform velocity u (ρ = 1).
    pub fn init_uniform(&mut self, u: [f64; 3]) {
        let f = lattice::equilibrium_shifted(0.0, u);
        for idx in 0..self.cells() {
            self.set_populations(idx, &f);
        }
    }

    /// Sets every cell to rest, ρ = 1, u = 0.
    pub fn init_rest(&mut self) {
        self.f.fill(S::default());
        self.swapped = false;
        self.step_u_at = u64::MAX;
    }

    /// Density and physical velocity of a cell: ρ = Σ f*, ρu = Σ c f* − F/2 (see module doc).
    #[inline]
    pub fn density_velocity(&self, idx: usize) -> (f64, [f64; 3]) {
        self.density_velocity_of(idx, &self.populations(idx))
    }

    /// [`Self::density_velocity`] of cell `idx` from its populations `f`.
    #[inline]
    fn density_velocity_of(&self, idx: usize, f: &[f64; Q]) -> (f64, [f64; 3]) {
        let (drho, j) = lattice::moments(f);
        let rho = 1.0 + drho;
        let force = self.force.get(idx);
        let u = [
            (j[0] - 0.5 * force[0]) / rho,
            (j[1] - 0.5 * force[1]) / rho,
            (j[2] - 0.5 * force[2]) / rho,
        ];
        (rho, u)
    }

    /// Physical velocity at a cell (with the half-force correction).
    #[inline]
    pub fn velocity(&self, idx: usize) -> [f64; 3] {
        self.density_velocity(idx).1
    }

    /// Rows per work item: enough cells for long sequential copies, little enough that the
    /// 19-direction buffer stays in L2 (19 · 8 B · 1024 cells ≈ 152 KiB).
    fn rows_per_block(&self) -> usize {
        (1024 / self.nx).clamp(1, self.ny)
    }

    /// One time step: stream and collide with the current force field, walls included
    /// (pull from the second lattice, or the next of the two AA steps).
    pub fn step(&mut self) {
        self.step_with(None)
    }

    /// [`Self::step`] with the force of the active rows computed inside the sweep: each work
    /// item first sets the cells of its active rows to the uniform force and lets `src` add
    /// the rest ([`RowForces`]), then collides them while they are in cache. The field holds
    /// the same values afterwards as if they had been written before the step, so outputs
    /// and the interpolation read it as usual. The rows marked active
    /// ([`ForceField::plan_rows`]) are the ones filled.
    pub fn step_filling(&mut self, src: &dyn RowForces) {
        self.step_with(Some(src))
    }

    fn step_with(&mut self, fill: Option<&dyn RowForces>) {
        match (self.streaming, self.swapped) {
            (Streaming::TwoLattice, _) => {
                self.step_kind::<PULL>(fill);
                std::mem::swap(&mut self.f, &mut self.g);
            }
            (Streaming::Aa, false) => {
                self.step_kind::<AA_NEIGHBOUR>(fill);
                self.swapped = true;
            }
            (Streaming::Aa, true) => {
                self.step_kind::<AA_LOCAL>(fill);
                self.swapped = false;
            }
        }
        self.steps += 1;
        if self.step_u.is_some() {
            self.step_u_at = self.steps;
        }
    }

    /// The parallel sweep of one step of kind `KIND` over blocks of rows: wall planes and
    /// narrow boxes through the row-block gather ([`Self::update_block`]), the other rows
    /// through the vector kernel ([`Self::update_row_direct`]). Which cells take which path
    /// depends only on the geometry, so every streaming pattern does the same arithmetic.
    fn step_kind<const KIND: u8>(&mut self, fill: Option<&dyn RowForces>) {
        // Reads from `src`, writes through `dst`; the same array for the AA steps, which
        // therefore never touch `self.f` through a reference during the sweep.
        let (src, dst) = if KIND == PULL {
            (self.f.as_ptr(), SharedMut(self.g.as_mut_ptr()))
        } else {
            let p = self.f.as_mut_ptr();
            (p as *const S, SharedMut(p))
        };
        let src = SharedMut(src as *mut S);
        let vel = self.step_u.as_mut().map(|u| SharedMut(u.as_mut_ptr()));
        // The force rows a work item fills (only its own rows, before it reads them).
        let force_cells = SharedMut(self.force.f.as_mut_ptr());
        let uniform = self.force.uniform().unwrap_or([0.0; 3]);
        let this = &*self;
        let rows = this.rows_per_block();
        let per_plane = this.ny.div_ceil(rows);
        let exchanges: Vec<(usize, Vec<WallExchange>)> = (0..this.nz * per_plane)
            .into_par_iter()
            .map_init(
                || vec![0.0f64; Q * this.nx * rows],
                |scratch, task| {
                    let z = task / per_plane;
                    let y0 = (task % per_plane) * rows;
                    let y1 = (y0 + rows).min(this.ny);
                    let mut ex = if this.plane_touches_wall(z) {
                        vec![WallExchange::default(); y1 - y0]
                    } else {
                        Vec::new()
                    };
                    // (The whole wrapper is captured, not its raw-pointer field.)
                    let src = { src }.0 as *const S;
                    if let Some(fill) = fill {
                        let nx = this.nx;
                        for y in y0..y1 {
                            let row = y + this.ny * z;
                            if this.force.row_active(row) {
                                // SAFETY: row `row` belongs to this work item alone, and
                                // nothing reads it before this item collides it.
                                let cells = unsafe {
                                    std::slice::from_raw_parts_mut(
                                        { force_cells }.0.add(row * nx),
                                        nx,
                                    )
                                };
                                cells.fill(uniform);
                                fill.add_row(y, z, cells);
                            }
                        }
                    }
                    // SAFETY: each task reads and writes only the slots of its own rows: in
                    // `g` for two lattices; for the AA steps the slots the cells of these
                    // rows read are exactly the ones they write ([`aa`]), whole cache lines
                    // of each (array, row) pair.
                    unsafe {
                        if this.plane_touches_wall(z) || this.nx < 2 * LANES {
                            this.update_block::<KIND>(y0, y1, z, scratch, src, dst, vel, &mut ex);
                        } else {
                            for y in y0..y1 {
                                if this.force.row_active(y + this.ny * z) {
                                    this.update_row_direct::<true, KIND>(y, z, src, dst, vel);
                                } else {
                                    this.update_row_direct::<false, KIND>(y, z, src, dst, None);
                                }
                            }
                        }
                    }
                    stream_fence();
                    (y0, ex)
                },
            )
            .collect();
        // Per row y: the bottom links of plane 0 and the top links of plane nz − 1.
        let mut rows = vec![WallExchange::default(); self.ny];
        for (y0, ex) in &exchanges {
            for (r, e) in rows[*y0..].iter_mut().zip(ex) {
                for a in 0..3 {
                    r.bottom[a] += e.bottom[a];
                    r.top[a] += e.top[a];
                }
            }
        }
        self.wall_rows = rows;
    }

    /// The momentum exchanged with the walls in the last step, per lattice row y (the links of
    /// cells (·, y, 0) with the bottom wall and of (·, y, nz − 1) with the top), each summed
    /// in x order and direction order; [`Self::wall_exchange`] is their sum in y order
    /// ([`sum_wall_rows`]).
    pub fn wall_rows(&self) -> &[WallExchange] {
        &self.wall_rows
    }

    /// Does plane z have links through a wall?
    fn plane_touches_wall(&self, z: usize) -> bool {
        (z == 0 && self.walls[0].is_some()) || (z + 1 == self.nz && self.walls[1].is_some())
    }

    /// The fused kernel for a row without wall links: LANES cells at a time, the 19 arriving
    /// populations loaded straight from their slots, collided in registers and stored.
    ///
    /// * `PULL`: loaded from the neighbours' rows of `src` (one unaligned vector load per
    ///   direction), stored at the cell in `dst` (aligned, streaming stores where available).
    /// * `AA_NEIGHBOUR`: loaded as for `PULL`, and f*_i stored back where the opposite
    ///   direction was loaded from, at x + c_i (one unaligned vector store per direction).
    /// * `AA_LOCAL`: loaded from the cell's own slots of the opposite directions, stored in its
    ///   own slots (aligned vector loads and stores, no neighbour).
    ///
    /// Blocks that need the periodic wrap in x (the first and the one holding x = nx − 1) gather
    /// (and for `AA_NEIGHBOUR` scatter) lane by lane; lanes past the row's end repeat its last
    /// cell and are stored only into the row's padding, which nothing reads. `AA_LOCAL` loads
    /// whole lines, padding lanes included, with no force on those: the padding, which only
    /// `AA_LOCAL` writes in the AA pattern, starts at zero and stays exactly zero (rest). (A
    /// lane gather there also made LLVM scalarise the whole f32 collision.)
    ///
    /// # Safety
    /// As [`Self::update_block`]; the row must not touch a wall and nx ≥ 2·LANES.
    unsafe fn update_row_direct<const FORCED: bool, const KIND: u8>(
        &self,
        y: usize,
        z: usize,
        src: *const S,
        dst: SharedMut<S>,
        vel: Option<SharedMut<[f64; 3]>>,
    ) {
        type V<S> = <S as Storage>::Lane;
        let l_ = <V<S> as RowLane<S>>::L;
        let (nx, ny, nz, pitch) = (self.nx, self.ny, self.nz, self.pitch);
        let base = pitch * (y + ny * z);
        let fbase = nx * (y + ny * z);
        // Memory row of the neighbour (y + dy, z + dz), periodic.
        let row = |dy: i32, dz: i32| {
            let ys = (y + ny).wrapping_add_signed(dy as isize) % ny;
            let zs = (z + nz).wrapping_add_signed(dz as isize) % nz;
            pitch * (ys + ny * zs)
        };
        let inp: [*const S; Q] = std::array::from_fn(|i| {
            if KIND == AA_LOCAL {
                src.add(OPP[i] * self.stride + base)
            } else {
                src.add(i * self.stride + row(-C[i][1], -C[i][2]))
            }
        });
        let out: [*mut S; Q] = std::array::from_fn(|i| {
            if KIND == AA_NEIGHBOUR {
                dst.0.add(OPP[i] * self.stride + row(C[i][1], C[i][2]))
            } else {
                dst.0.add(i * self.stride + base)
            }
        });
        let force = self.force.f.as_ptr().add(fbase);
        let rates = self.rates;
        let blocks = pitch / l_;
        // Streaming stores need aligned whole cache lines: every array starts 64-byte aligned,
        // `stride` and `pitch` are whole lines, so every block is one aligned line.
        let aligned = KIND == PULL && S::STREAMING_STORES && (out[0] as usize).is_multiple_of(64);
        for b in 0..blocks {
            let x0 = b * l_;
            let mut fl = [V::<S>::splat(0.0); Q];
            if KIND == AA_LOCAL {
                // Whole aligned lines, padding lanes included (see below).
                crate::for_each_q!(I, {
                    fl[I] = V::<S>::load(inp[I].add(x0));
                });
            } else if b == 0 || x0 + l_ >= nx {
                crate::for_each_q!(I, {
                    if KIND == AA_NEIGHBOUR && C[I][0] == 0 {
                        // No wrap in x: the whole line (padding lanes read the padding, zero
                        // in the AA pattern, and are not stored).
                        fl[I] = V::<S>::load(inp[I].add(x0));
                    } else {
                        fl[I] = V::<S>::gather(|l| {
                            let x = (x0 + l).min(nx - 1);
                            *inp[I].add(wrap_x(x, C[I][0], nx))
                        });
                    }
                });
            } else {
                crate::for_each_q!(I, {
                    // One unaligned vector load per direction.
                    fl[I] = V::<S>::load(inp[I].offset(x0 as isize - C[I][0] as isize));
                });
            }
            let edge = b == 0 || x0 + l_ >= nx;
            if FORCED {
                let mut fv = [V::<S>::splat(0.0); 3];
                for a in 0..3 {
                    fv[a] = if KIND != AA_LOCAL {
                        V::<S>::gather_f64(|l| {
                            (*force.add(if edge { (x0 + l).min(nx - 1) } else { x0 + l }))[a]
                        })
                    } else if x0 + l_ <= nx {
                        V::<S>::gather_f64(|l| (*force.add(x0 + l))[a])
                    } else {
                        // Padding lanes of the local step get no force, so the padding, zero
                        // from the start, stays exactly at rest.
                        V::<S>::gather_f64(|l| {
                            if x0 + l < nx {
                                (*force.add(x0 + l))[a]
                            } else {
                                0.0
                            }
                        })
                    };
                }
                let u = lattice::collide_guo(&mut fl, fv, rates);
                if let Some(vel) = vel {
                    for l in 0..l_.min(nx - x0) {
                        *vel.0.add(fbase + x0 + l) = [u[0].lane(l), u[1].lane(l), u[2].lane(l)];
                    }
                }
            } else {
                lattice::collide(&mut fl, rates);
            }
            if KIND == AA_NEIGHBOUR {
                if edge {
                    // Only the row's own cells, each to (x + c_x) mod nx: a whole line where
                    // there is neither wrap nor padding.
                    let whole = x0 + l_ <= nx;
                    crate::for_each_q!(I, {
                        if C[I][0] == 0 && whole {
                            fl[I].store(out[I].add(x0));
                        } else {
                            for l in 0..l_.min(nx - x0) {
                                *out[I].add(wrap_x(x0 + l, -C[I][0], nx)) = S::store(fl[I].lane(l));
                            }
                        }
                    });
                } else {
                    crate::for_each_q!(I, {
                        fl[I].store(out[I].offset(x0 as isize + C[I][0] as isize));
                    });
                }
            } else if aligned {
                crate::for_each_q!(I, {
                    fl[I].stream(out[I].add(x0));
                });
            } else {
                crate::for_each_q!(I, {
                    fl[I].store(out[I].add(x0));
                });
            }
        }
    }

    /// Gathers the populations arriving at rows y0..y1 of plane z into `scratch`
    /// (direction-major, f64), collides them and writes them through `dst`, for the step kind
    /// `KIND` (see [`Self::update_row_direct`]). A population arriving through a wall is the
    /// opposite post-collision population of the same cell plus Ladd's term; it sits in the
    /// cell's own slot of that opposite direction in every layout, and in the AA steps the
    /// population leaving into the wall is stored there again ([`aa`]).
    ///
    /// # Safety
    /// `src` and `dst` must point to population arrays of this fluid's layout (the same one
    /// for the AA kinds), and no other thread may access the slots of these rows concurrently.
    // The kernel's whole context (rows, buffers, outputs) in one call on the hot path.
    #[allow(clippy::too_many_arguments)]
    unsafe fn update_block<const KIND: u8>(
        &self,
        y0: usize,
        y1: usize,
        z: usize,
        scratch: &mut [f64],
        src: *const S,
        dst: SharedMut<S>,
        vel: Option<SharedMut<[f64; 3]>>,
        ex: &mut [WallExchange],
    ) {
        let (nx, ny, nz, pitch) = (self.nx, self.ny, self.nz, self.pitch);
        // The buffer is dense (rows of nx); memory rows are `pitch` apart.
        let fbase = nx * (y0 + ny * z);
        let len = nx * (y1 - y0);
        let mem_row = |y: usize, z: usize| pitch * (y + ny * z);
        // Row `m` of direction array i, as a slice (read only while no store is under way).
        let read =
            |i: usize, m: usize| std::slice::from_raw_parts(src.add(i * self.stride + m), nx);
        for i in 0..Q {
            let out = &mut scratch[i * len..(i + 1) * len];
            let zs = z as isize - C[i][2] as isize;
            if let Some(uw) = self.wall_of(zs) {
                // Half-way bounce-back with Ladd's moving-wall term.
                let ladd = 6.0 * W[i] * (CF[i][0] * uw[0] + CF[i][1] * uw[1] + CF[i][2] * uw[2]);
                for y in y0..y1 {
                    let src = read(OPP[i], mem_row(y, z));
                    let mut sum = 0.0;
                    for (o, s) in out[(y - y0) * nx..][..nx].iter_mut().zip(src) {
                        let fo = s.load();
                        *o = fo + ladd;
                        sum += fo + *o;
                    }
                    // Momentum to the wall per link: c_ī (f*_ī + f_i), unshifted: + 2 w_i
                    // each; summed per row (the canonical order of [`Self::wall_rows`]).
                    let m = sum + 2.0 * W[i] * nx as f64;
                    let row = &mut ex[y - y0];
                    let acc = if zs < 0 {
                        &mut row.bottom
                    } else {
                        &mut row.top
                    };
                    for a in 0..3 {
                        acc[a] -= CF[i][a] * m;
                    }
                }
                continue;
            }
            if KIND == AA_LOCAL {
                for y in y0..y1 {
                    copy_row(&mut out[(y - y0) * nx..][..nx], read(OPP[i], mem_row(y, z)));
                }
                continue;
            }
            let zs = zs.rem_euclid(nz as isize) as usize;
            for y in y0..y1 {
                let ys = (y + ny).wrapping_add_signed(-(C[i][1] as isize)) % ny;
                let src = read(i, mem_row(ys, zs));
                gather_shifted(&mut out[(y - y0) * nx..][..nx], src, nx, C[i][0]);
            }
        }
        if self.force.rows_active(y0 + ny * z, y1 + ny * z) {
            let r = fbase..fbase + len;
            let force = &self.force.f[r];
            let vel = vel.map(|v| std::slice::from_raw_parts_mut(v.0.add(fbase), len));
            collide_cells::<true>(&mut scratch[..Q * len], len, force, self.rates, vel);
        } else {
            collide_cells::<false>(&mut scratch[..Q * len], len, &[], self.rates, None);
        }
        for i in 0..Q {
            let zt = z as isize + C[i][2] as isize;
            // AA_NEIGHBOUR: f*_i goes to the slot of the opposite direction at x + c_i, or,
            // leaving through a wall, stays in the cell's own slot i.
            let push = KIND == AA_NEIGHBOUR && self.wall_of(zt).is_none();
            for y in y0..y1 {
                let s = &scratch[i * len + (y - y0) * nx..][..nx];
                if push {
                    let yt = (y + ny).wrapping_add_signed(C[i][1] as isize) % ny;
                    let zt = zt.rem_euclid(nz as isize) as usize;
                    let d = std::slice::from_raw_parts_mut(
                        dst.0.add(OPP[i] * self.stride + mem_row(yt, zt)),
                        nx,
                    );
                    scatter_shifted(d, s, nx, C[i][0]);
                } else {
                    let d = std::slice::from_raw_parts_mut(
                        dst.0.add(i * self.stride + mem_row(y, z)),
                        nx,
                    );
                    for (o, v) in d.iter_mut().zip(s) {
                        *o = S::store(*v);
                    }
                }
            }
        }
    }

    /// The wall a link to plane `zs` crosses (its velocity), if plane `zs` is beyond one.
    #[inline]
    fn wall_of(&self, zs: isize) -> Option<[f64; 3]> {
        if zs < 0 {
            self.walls[0]
        } else if zs >= self.nz as isize {
            self.walls[1]
        } else {
            None
        }
    }

    /// Calls `f(idx, f*)` for every cell of plane z in index order, with its canonical
    /// populations read a whole row at a time ([`Self::canonical_row`]: contiguous copies in
    /// either layout, where cell-by-cell lookups in the AA swapped layout cost ten times more).
    fn for_each_in_plane(&self, z: usize, mut f: impl FnMut(usize, &[f64; Q])) {
        let nx = self.nx;
        let mut buf = vec![0.0; Q * nx];
        for y in 0..self.ny {
            self.canonical_row(y, z, &mut buf);
            let idx0 = self.index(0, y, z);
            for x in 0..nx {
                let p: [f64; Q] = std::array::from_fn(|k| buf[k * nx + x]);
                f(idx0 + x, &p);
            }
        }
    }

    /// One [`RowStats`] for each lattice row r = y + ny z in `rows`, scanned in parallel (each
    /// row in x order, from its canonical populations read a whole row at a time).
    pub fn row_stats(&self, rows: std::ops::Range<usize>) -> Vec<RowStats> {
        let nx = self.nx;
        rows.into_par_iter()
            .map_init(
                || vec![0.0; Q * nx],
                |buf, r| {
                    let (y, z) = (r % self.ny, r / self.ny);
                    self.canonical_row(y, z, buf);
                    let idx0 = self.index(0, y, z);
                    RowStats::scan(nx, |x| {
                        let f: [f64; Q] = std::array::from_fn(|k| buf[k * nx + x]);
                        (f, self.force.get(idx0 + x))
                    })
                },
            )
            .collect()
    }

    /// Mass, momentum, speed and density extremes of the whole lattice in the canonical order
    /// of [`stats`] (thread-count independent).
    pub fn stats(&self) -> FieldStats {
        FieldStats::combine(self.nx, self.ny, &self.row_stats(0..self.ny * self.nz))
    }

    /// Total mass Σρ ([`Self::stats`]).
    pub fn mass(&self) -> f64 {
        self.stats().mass
    }

    /// Total stored momentum Σ_x Σ_i c_i f*_i (post-collision, i.e. including this step's force).
    pub fn momentum(&self) -> [f64; 3] {
        self.stats().momentum
    }

    /// Largest speed |u| over the lattice and the cell where it occurs; NaN anywhere is
    /// reported as an infinite speed at the first such cell.
    pub fn max_speed(&self) -> (f64, usize) {
        self.stats().max_speed
    }

    /// Wall shear stresses (top, bottom) from the momentum exchanged in the last step:
    /// σ_xz at each wall, positive for the simple shear with the top wall moving in +x
    /// (equal to μγ̇ in Couette flow). Zero for a periodic domain.
    pub fn wall_shear_stress(&self) -> (f64, f64) {
        let area = (self.nx * self.ny) as f64;
        let wall = self.wall_exchange();
        (-wall.top[0] / area, wall.bottom[0] / area)
    }

    /// Density and velocity of every cell, in index order (for output).
    pub fn fields(&self) -> (Vec<f64>, Vec<[f64; 3]>) {
        let mut rho = vec![0.0; self.cells()];
        let mut u = vec![[0.0; 3]; self.cells()];
        let plane = self.nx * self.ny;
        rho.par_chunks_mut(plane)
            .zip(u.par_chunks_mut(plane))
            .enumerate()
            .for_each(|(z, (r, v))| {
                let idx0 = self.index(0, 0, z);
                self.for_each_in_plane(z, |idx, f| {
                    let (rr, vv) = self.density_velocity_of(idx, f);
                    r[idx - idx0] = rr;
                    v[idx - idx0] = vv;
                });
            });
        (rho, u)
    }

    /// Density and velocity of the cells of rows y ∈ `ys` of planes z ∈ `zs`, in the order
    /// (z, y, x): a block of [`Self::fields`].
    pub fn fields_of_rows(
        &self,
        ys: std::ops::Range<usize>,
        zs: std::ops::Range<usize>,
    ) -> (Vec<f64>, Vec<[f64; 3]>) {
        let (nx, h) = (self.nx, ys.len());
        let mut rho = vec![0.0; nx * h * zs.len()];
        let mut u = vec![[0.0; 3]; nx * h * zs.len()];
        let mut buf = vec![0.0; Q * nx];
        for (kz, z) in zs.enumerate() {
            for (k, y) in ys.clone().enumerate() {
                self.canonical_row(y, z, &mut buf);
                let idx0 = self.index(0, y, z);
                let o = nx * (k + h * kz);
                for x in 0..nx {
                    let f: [f64; Q] = std::array::from_fn(|d| buf[d * nx + x]);
                    (rho[o + x], u[o + x]) = self.density_velocity_of(idx0 + x, &f);
                }
            }
        }
        (rho, u)
    }

    /// Appends the stored populations of directions `dirs` of rows y ∈ `ys` of planes z ∈ `zs`
    /// to `out`, in the order (direction, z, y, x): what a neighbouring block pulls from its
    /// edge ([`crate::parallel`]). Two lattices only (the AA pattern's swapped layout keeps them
    /// elsewhere).
    pub fn pack(
        &self,
        ys: std::ops::Range<usize>,
        zs: std::ops::Range<usize>,
        dirs: &[usize],
        out: &mut Vec<f64>,
    ) {
        assert!(
            !self.swapped,
            "pack: the lattice is in the AA swapped layout"
        );
        for &i in dirs {
            for z in zs.clone() {
                for y in ys.clone() {
                    let start = i * self.stride + self.pitch * (y + self.ny * z);
                    out.extend(self.f[start..start + self.nx].iter().map(|v| v.load()));
                }
            }
        }
    }

    /// Overwrites directions `dirs` of rows `ys` of planes `zs` with values laid out as
    /// [`Self::pack`] writes them (exact: they came from the same storage precision).
    pub fn unpack(
        &mut self,
        ys: std::ops::Range<usize>,
        zs: std::ops::Range<usize>,
        dirs: &[usize],
        data: &[f64],
    ) {
        assert!(
            !self.swapped,
            "unpack: the lattice is in the AA swapped layout"
        );
        assert_eq!(
            data.len(),
            dirs.len() * zs.len() * ys.len() * self.nx,
            "unpack: wrong length"
        );
        let mut chunks = data.chunks_exact(self.nx);
        for &i in dirs {
            for z in zs.clone() {
                for y in ys.clone() {
                    let start = i * self.stride + self.pitch * (y + self.ny * z);
                    let src = chunks.next().expect("length checked");
                    for (d, v) in self.f[start..start + self.nx].iter_mut().zip(src) {
                        *d = S::store(*v);
                    }
                }
            }
        }
    }

    /// The stored populations of rows y ∈ `ys` of planes z ∈ `zs` as little-endian bytes in
    /// the storage precision, in the order (direction, z, y, x): a block of
    /// [`Self::export_populations`], in canonical form.
    pub fn export_rows(&self, ys: std::ops::Range<usize>, zs: std::ops::Range<usize>) -> Vec<u8> {
        let nx = self.nx;
        let mut out = Vec::with_capacity(Q * nx * ys.len() * zs.len() * S::BYTES);
        let mut buf = vec![0.0; Q * nx];
        let mut per_dir: Vec<Vec<u8>> = vec![Vec::new(); Q];
        for z in zs {
            for y in ys.clone() {
                self.canonical_row(y, z, &mut buf);
                for (i, r) in per_dir.iter_mut().enumerate() {
                    for v in &buf[i * nx..(i + 1) * nx] {
                        S::store(*v).write_le(r);
                    }
                }
            }
        }
        for r in per_dir {
            out.extend(r);
        }
        out
    }

    /// Restores rows y ∈ `ys` of planes z ∈ `zs` from bytes laid out as [`Self::export_rows`]
    /// writes them; the lattice must be in the canonical layout (two lattices, or AA after an
    /// even step).
    pub fn import_rows(
        &mut self,
        ys: std::ops::Range<usize>,
        zs: std::ops::Range<usize>,
        bytes: &[u8],
    ) -> Result<(), String> {
        if self.swapped {
            return Err("import_rows: the lattice is in the AA swapped layout".into());
        }
        let (nx, h) = (self.nx, ys.len());
        let expected = Q * nx * h * zs.len() * S::BYTES;
        if bytes.len() != expected {
            return Err(format!(
                "population slab has {} bytes, expected {expected}",
                bytes.len()
            ));
        }
        let mut chunks = bytes.chunks_exact(nx * S::BYTES);
        for i in 0..Q {
            for z in zs.clone() {
                for y in ys.clone() {
                    let start = i * self.stride + self.pitch * (y + self.ny * z);
                    let src = chunks.next().expect("length checked");
                    for (d, b) in self.f[start..start + nx]
                        .iter_mut()
                        .zip(src.chunks_exact(S::BYTES))
                    {
                        *d = S::read_le(b);
                    }
                }
            }
        }
        self.step_u_at = u64::MAX;
        Ok(())
    }

    /// Sets the step counter (a distributed fluid restoring its slab from a checkpoint).
    pub fn set_steps(&mut self, steps: u64) {
        self.steps = steps;
    }

    /// The raw shifted population arrays (direction-major, `stride` apart, rows `pitch` long
    /// including their padding), as stored: in the AA pattern's swapped layout after an odd
    /// number of AA steps ([`aa`]). [`Self::export_populations`] gives the canonical state.
    pub fn raw_populations(&self) -> (&[S], usize) {
        (&self.f[..], self.stride)
    }

    /// The stored (shifted, post-collision) populations of every cell as little-endian bytes in
    /// the storage precision, direction after direction (Q · cells values, no padding): the
    /// exact state for a checkpoint. Always the canonical f* (un-swapped after an odd number of
    /// AA steps), so a checkpoint of either streaming pattern resumes in the other.
    pub fn export_populations(&self) -> Vec<u8> {
        // Dense cell order (x fastest), without the row padding: the format does not depend
        // on the memory layout.
        let n = self.cells();
        let mut out = Vec::with_capacity(Q * n * S::BYTES);
        if self.swapped {
            let mut buf = vec![0.0; Q * self.nx];
            let mut rows: Vec<Vec<u8>> = (0..Q).map(|_| Vec::with_capacity(n * S::BYTES)).collect();
            for z in 0..self.nz {
                for y in 0..self.ny {
                    self.canonical_row(y, z, &mut buf);
                    for (i, r) in rows.iter_mut().enumerate() {
                        for v in &buf[i * self.nx..(i + 1) * self.nx] {
                            S::store(*v).write_le(r);
                        }
                    }
                }
            }
            return rows.concat();
        }
        for i in 0..Q {
            for row in 0..self.ny * self.nz {
                let start = i * self.stride + row * self.pitch;
                for v in &self.f[start..start + self.nx] {
                    v.write_le(&mut out);
                }
            }
        }
        out
    }

    /// Restores populations written by [`Fluid::export_populations`] (by either streaming
    /// pattern) and the step counter; the lattice is then in the canonical layout. The force
    /// field is left as it is: the run rebuilds it before every step.
    pub fn set_raw_populations(&mut self, bytes: &[u8], steps: u64) -> Result<(), String> {
        self.set_populations_in_layout(bytes, steps, false)
    }

    /// [`Self::set_raw_populations`] with the bytes in the AA pattern's swapped layout when
    /// `swapped` (each direction array as the slots hold it after an odd AA step, [`aa`]), as
    /// an in-place solver elsewhere (the GPU's) keeps them; the lattice is then swapped too, so
    /// observables and [`Self::export_populations`] give the canonical state. `swapped` needs
    /// the AA pattern.
    pub fn set_populations_in_layout(
        &mut self,
        bytes: &[u8],
        steps: u64,
        swapped: bool,
    ) -> Result<(), String> {
        if swapped && self.streaming != Streaming::Aa {
            return Err("the swapped layout is the AA pattern's; this lattice has two".into());
        }
        let n = self.cells();
        let expected = Q * n * S::BYTES;
        if bytes.len() != expected {
            return Err(format!(
                "population data has {} bytes, expected {expected} ({Q} x {n} cells x {} B, {})",
                bytes.len(),
                S::BYTES,
                S::NAME
            ));
        }
        let (nx, pitch, stride) = (self.nx, self.pitch, self.stride);
        for i in 0..Q {
            let src = &bytes[i * n * S::BYTES..(i + 1) * n * S::BYTES];
            for (row, chunk) in src.chunks_exact(nx * S::BYTES).enumerate() {
                let start = i * stride + row * pitch;
                for (d, b) in self.f[start..start + nx]
                    .iter_mut()
                    .zip(chunk.chunks_exact(S::BYTES))
                {
                    *d = S::read_le(b);
                }
            }
        }
        self.steps = steps;
        self.swapped = swapped;
        self.step_u_at = u64::MAX;
        Ok(())
    }
}

/// The sum of per-row wall exchanges in row order: the canonical total of
/// [`Fluid::wall_exchange`], the same however the rows were computed or split between ranks.
pub fn sum_wall_rows<'a>(rows: impl IntoIterator<Item = &'a WallExchange>) -> WallExchange {
    let mut wall = WallExchange::default();
    for r in rows {
        for a in 0..3 {
            wall.bottom[a] += r.bottom[a];
            wall.top[a] += r.top[a];
        }
    }
    wall
}

/// (x − c_x) mod nx for 0 ≤ x < nx, without a division.
#[inline(always)]
fn wrap_x(x: usize, cx: i32, nx: usize) -> usize {
    match cx {
        1 if x == 0 => nx - 1,
        1 => x - 1,
        -1 if x + 1 == nx => 0,
        -1 => x + 1,
        _ => x,
    }
}

/// Stores the values of one row `s` at (x + c_x) mod nx of `d` (the push of the AA step).
#[inline(always)]
fn scatter_shifted<S: Storage>(d: &mut [S], s: &[f64], nx: usize, cx: i32) {
    match cx {
        0 => {
            for (o, v) in d.iter_mut().zip(s) {
                *o = S::store(*v);
            }
        }
        1 => {
            for (o, v) in d[1..].iter_mut().zip(&s[..nx - 1]) {
                *o = S::store(*v);
            }
            d[0] = S::store(s[nx - 1]);
        }
        _ => {
            for (o, v) in d[..nx - 1].iter_mut().zip(&s[1..]) {
                *o = S::store(*v);
            }
            d[nx - 1] = S::store(s[0]);
        }
    }
}

/// Copies whole rows `src` into `out` shifted by c_x along x with the periodic wrap:
/// out[r, x] = src[r, (x − c_x) mod nx]. One long copy, then one fix-up per row.
#[inline(always)]
fn gather_shifted<S: Storage>(out: &mut [f64], src: &[S], nx: usize, cx: i32) {
    let n = out.len();
    match cx {
        0 => copy_row(out, src),
        1 => {
            copy_row(&mut out[1..], &src[..n - 1]);
            for r in (0..n).step_by(nx) {
                out[r] = src[r + nx - 1].load();
            }
        }
        _ => {
            copy_row(&mut out[..n - 1], &src[1..]);
            for r in (0..n).step_by(nx) {
                out[r + nx - 1] = src[r].load();
            }
        }
    }
}

#[inline(always)]
fn copy_row<S: Storage>(out: &mut [f64], src: &[S]) {
    for (o, s) in out.iter_mut().zip(src) {
        *o = s.load();
    }
}

/// The collision of `nx` cells in place in the direction-major buffer: LANES cells at a time
/// through the same per-cell formulas as [`lattice::collide_guo`], then the remainder one
/// by one.
#[inline(always)]
fn collide_cells<const FORCED: bool>(
    scratch: &mut [f64],
    nx: usize,
    force: &[[f64; 3]],
    rates: lattice::Rates,
    mut vel: Option<&mut [[f64; 3]]>,
) {
    use lattice::Lanes;
    let blocks = nx / LANES;
    for b in 0..blocks {
        let x0 = b * LANES;
        let mut f = [Lanes([0.0; LANES]); Q];
        crate::for_each_q!(I, {
            f[I].0.copy_from_slice(&scratch[I * nx + x0..][..LANES]);
        });
        if FORCED {
            let mut fv = [Lanes([0.0; LANES]); 3];
            for a in 0..3 {
                fv[a].0 = std::array::from_fn(|l| force[x0 + l][a]);
            }
            let u = lattice::collide_guo(&mut f, fv, rates);
            if let Some(v) = vel.as_mut() {
                for l in 0..LANES {
                    v[x0 + l] = [u[0].0[l], u[1].0[l], u[2].0[l]];
                }
            }
        } else {
            lattice::collide(&mut f, rates);
        }
        crate::for_each_q!(I, {
            scratch[I * nx + x0..][..LANES].copy_from_slice(&f[I].0);
        });
    }
    for x in blocks * LANES..nx {
        let mut f = [0.0; Q];
        for i in 0..Q {
            f[i] = scratch[i * nx + x];
        }
        if FORCED {
            let u = lattice::collide_guo(&mut f, force[x], rates);
            if let Some(v) = vel.as_mut() {
                v[x] = u;
            }
        } else {
            lattice::collide(&mut f, rates);
        }
        for i in 0..Q {
            scratch[i * nx + x] = f[i];
        }
    }
}

#[cfg(test)]
mod tests;
