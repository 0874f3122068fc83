//! The coupled IB-LB time step (docs/design.md §4):
//!
//! 1. membrane forces from the current node positions (elastic + viscous) and contact forces
//!    (node–node between capsules, node–wall; [`crate::contact`]);
//! 2. spread them onto the lattice, F(x) = Σ_i φ_i Δ(x_i − x) (the field is cleared first,
//!    only where it was written);
//! 3. LB collide and stream with that F;
//! 4. interpolate the velocity of the step (with the half-force correction) to every node and
//!    move it, x_i ← x_i + u(x_i) Δt.

use crate::contact::{contact_forces, ContactBox, ContactParams, ContactStats};
use crate::ibm::KernelKind;
use crate::ibm::{self, Grid, WallError};
pub use crate::membrane::self_mobility::ViscousMove;
use crate::membrane::Capsules;
use crate::parallel::capsules::{self as owned, Ownership};
use crate::sim::FluidSolver;
use rayon::prelude::*;
use std::time::Instant;

/// Accumulated wall time of each phase of the coupled step, in seconds.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct PhaseTimes {
    pub membrane_forces: f64,
    pub contact: f64,
    pub spread: f64,
    pub fluid: f64,
    pub interpolate: f64,
    /// Distributed runs: the ghost-node costs, not counted in the phases above: packing,
    /// sending and merging the ghost nodes, sending back and placing their velocities, and
    /// migrating capsules.
    pub exchange: f64,
}

/// Fluid plus capsules, advanced together.
pub struct Coupled {
    pub fluid: Box<dyn FluidSolver>,
    pub capsules: Capsules,
    pub grid: Grid,
    pub kernel: KernelKind,
    /// Total nodal force of the last step (what was spread).
    pub forces: Vec<[f64; 3]>,
    /// Node velocities of the last step.
    pub velocities: Vec<[f64; 3]>,
    /// An external force added to every node of each capsule (e.g. buoyancy), one entry per
    /// capsule; zero by default.
    pub node_force: Vec<[f64; 3]>,
    /// Time spent in each phase since construction.
    pub times: PhaseTimes,
    /// Contact law and box; contact forces of the last step, separately (for the stresslet).
    pub contact: ContactParams,
    pub(crate) contact_box: ContactBox,
    pub(crate) owner: Vec<u32>,
    pub contact_forces: Vec<[f64; 3]>,
    /// What the last contact pass found.
    pub contact_stats: ContactStats,
    pub(crate) spread_buffers: ibm::SpreadBuffers,
    /// Which capsules this rank holds, when the fluid is distributed over ranks
    /// ([`crate::parallel::capsules`]); `None` in a serial run. The per-node and per-capsule
    /// vectors above always refer to the capsules held.
    pub(crate) ranks: Option<Ownership>,
    /// How nodes move when the membrane is viscous ([`ViscousMove`]).
    pub viscous_move: ViscousMove,
    /// Scratch of the semi-implicit move: self-mobility and displacement of every node held.
    mobility: Vec<f64>,
    displacement: Vec<[f64; 3]>,
    /// Most conjugate-gradient iterations of a semi-implicit move so far.
    pub max_move_iterations: usize,
}

impl Coupled {
    pub fn new(
        mut fluid: Box<dyn FluidSolver>,
        capsules: Capsules,
        kernel: KernelKind,
        periodic_z: bool,
    ) -> Self {
        let grid = Grid {
            size: fluid.size(),
            periodic_z,
        };
        let n = capsules.num_nodes();
        let [nx, ny, nz] = grid.size.map(|v| v as f64);
        let contact_box = ContactBox {
            length: [nx, ny, nz],
            periodic: [true, true, periodic_z],
            walls: (!periodic_z).then_some((-0.5, nz - 0.5)),
        };
        let mut owner = vec![0u32; n];
        for c in 0..capsules.len() {
            owner[capsules.node_range(c)].fill(c as u32);
        }
        let contact = ContactParams::paper(capsules.params().k_s);
        fluid.keep_step_velocity(true);
        let counts: Vec<usize> = (0..capsules.len())
            .map(|c| capsules.node_range(c).len())
            .collect();
        let ranks = Ownership::new(crate::parallel::world(), &*fluid, &counts);
        Self {
            fluid,
            capsules,
            grid,
            kernel,
            forces: vec![[0.0; 3]; n],
            velocities: vec![[0.0; 3]; n],
            node_force: vec![[0.0; 3]; owner.last().map_or(0, |&c| c as usize + 1)],
            times: PhaseTimes::default(),
            contact,
            contact_box,
            owner,
            contact_forces: vec![[0.0; 3]; n],
            contact_stats: ContactStats::default(),
            spread_buffers: ibm::SpreadBuffers::default(),
            ranks,
            viscous_move: ViscousMove::Explicit,
            mobility: Vec::new(),
            displacement: Vec::new(),
            max_move_iterations: 0,
        }
    }

    /// Makes every capsule present on this rank (collective in a distributed run; nothing in a
    /// serial one): outputs, checks and checkpoints read all capsules. The next step keeps only
    /// the owned ones again.
    pub fn replicate(&mut self) {
        owned::replicate(self)
    }

    /// Keeps only the capsules this rank owns (after [`Coupled::replicate`]; no collective,
    /// nothing in a serial run).
    pub fn own(&mut self) {
        owned::own(self)
    }

    /// Whether the capsules are shared between ranks (the fluid is distributed).
    pub fn is_distributed(&self) -> bool {
        self.ranks.is_some()
    }

    /// Checks this rank's nodes (finite, stencils between the walls) and agrees with the other
    /// ranks; if any rank found a bad node, every rank gathers all capsules, so that the
    /// checks that follow ([`crate::sim::stability::check_nodes`], [`Coupled::check_inside`])
    /// report the same node on all of them. Once per step; nothing in a serial run.
    pub fn agree_nodes(&mut self) {
        let Some(o) = &self.ranks else { return };
        if o.replicated || o.agreed {
            return;
        }
        let bad = self
            .capsules
            .positions()
            .iter()
            .any(|p| !p.iter().all(|v| v.is_finite()))
            || self.check_inside().is_err();
        let any = o.comm.max_i64(bad as i64) != 0;
        if any {
            self.replicate();
        }
        if let Some(o) = &mut self.ranks {
            o.agreed = true;
        }
    }

    /// Capsule and local node index of global node `n`.
    pub fn capsule_of(&self, n: usize) -> (usize, usize) {
        let c = (0..self.capsules.len())
            .find(|&c| self.capsules.node_range(c).contains(&n))
            .unwrap_or(0);
        (c, n - self.capsules.node_range(c).start)
    }

    /// Checks that every membrane stencil stays between the walls.
    pub fn check_inside(&self) -> Result<(), WallError> {
        ibm::check_inside(&self.grid, self.kernel, self.capsules.positions(), |n| {
            self.capsule_of(n)
        })
    }

    /// One coupled step.
    pub fn step(&mut self) -> Result<(), WallError> {
        if self.ranks.is_some() {
            self.agree_nodes();
            // Unless the capsules are gathered (for outputs, or because some rank found a bad
            // node), the agreed check has passed every node held here already.
            if self.ranks.as_ref().is_some_and(|o| o.replicated) {
                self.check_inside()?;
            }
            owned::step_owned(self);
            if let Some(o) = &mut self.ranks {
                o.agreed = false;
            }
            return Ok(());
        }
        let t0 = Instant::now();
        self.check_inside()?;
        self.capsules.compute_forces(1.0);
        let tc = Instant::now();
        self.contact_stats = contact_forces(
            self.capsules.positions(),
            &self.owner,
            &self.contact_box,
            &self.contact,
            &mut self.contact_forces,
        );
        self.sum_forces();
        let t1 = Instant::now();
        self.fluid.spread(
            &mut self.spread_buffers,
            &self.grid,
            self.kernel,
            self.capsules.positions(),
            &self.forces,
        );
        let t2 = Instant::now();
        self.fluid.step();
        let t3 = Instant::now();
        self.fluid.interpolate(
            &self.grid,
            self.kernel,
            self.capsules.positions(),
            &mut self.velocities,
        );
        self.move_nodes();
        let t4 = Instant::now();
        self.times.membrane_forces += (tc - t0).as_secs_f64();
        self.times.contact += (t1 - tc).as_secs_f64();
        self.times.spread += (t2 - t1).as_secs_f64();
        self.times.fluid += (t3 - t2).as_secs_f64();
        self.times.interpolate += (t4 - t3).as_secs_f64();
        Ok(())
    }

    /// The total force of every node held: ((elastic + viscous) + contact) + external, the one
    /// order of the sum in serial and distributed steps.
    pub(crate) fn sum_forces(&mut self) {
        let node_force = &self.node_force;
        self.forces
            .par_iter_mut()
            .zip(self.capsules.elastic_forces())
            .zip(self.capsules.viscous_forces())
            .zip(&self.contact_forces)
            .zip(&self.owner)
            .with_min_len(4096)
            .for_each(|((((f, e), v), k), c)| {
                let g = node_force[*c as usize];
                *f = std::array::from_fn(|a| e[a] + v[a] + k[a] + g[a]);
            });
    }

    /// Moves every node held: by its interpolated velocity, x ← x + u Δt, or by the
    /// semi-implicit displacement of [`ViscousMove::SelfMobility`] (which then replaces the
    /// stored node velocities).
    pub(crate) fn move_nodes(&mut self) {
        if let ViscousMove::SelfMobility { scale, iterations } = self.viscous_move {
            if self.capsules.model().viscosity.is_active() {
                let kernel = self.kernel;
                let n = self.capsules.num_nodes();
                self.mobility.resize(n, 0.0);
                self.displacement.resize(n, [0.0; 3]);
                self.mobility
                    .par_iter_mut()
                    .zip(self.capsules.positions())
                    .with_min_len(4096)
                    .for_each(|(m, p)| *m = scale * kernel.self_weight(*p));
                let it = self.capsules.self_mobility_moves(
                    1.0,
                    &self.mobility,
                    &self.velocities,
                    &mut self.displacement,
                    iterations,
                );
                self.max_move_iterations = self.max_move_iterations.max(it);
                std::mem::swap(&mut self.velocities, &mut self.displacement);
            }
        }
        self.capsules
            .positions_mut()
            .par_iter_mut()
            .zip(&self.velocities)
            .with_min_len(4096)
            .for_each(|(x, u)| {
                x[0] += u[0];
                x[1] += u[1];
                x[2] += u[2];
            });
    }

    /// Stresslets of capsule c about `centroid`, S = −Σ_i (x_i − x_c) ⊗ φ_i symmetrised
    /// (docs/design.md §5; Batchelor 1970), separately for the elastic (membrane law and volume
    /// penalty), viscous (Maxwell branch) and contact forces of the last force pass.
    pub fn stresslets(&self, c: usize, centroid: [f64; 3]) -> Stresslets {
        let r = self.capsules.node_range(c);
        let x = &self.capsules.positions()[r.clone()];
        let st = |f: &[[f64; 3]]| stresslet(x, f, centroid);
        Stresslets {
            elastic: st(&self.capsules.elastic_forces()[r.clone()]),
            viscous: st(&self.capsules.viscous_forces()[r.clone()]),
            contact: st(&self.contact_forces[r]),
        }
    }

    /// Global indices of the capsules this rank holds, in the order `self.capsules` holds them:
    /// all of them (ascending) in a serial run and after [`Coupled::replicate`], else the owned
    /// ones.
    pub fn held(&self) -> Vec<usize> {
        match &self.ranks {
            Some(o) => o.ids.clone(),
            None => (0..self.capsules.len()).collect(),
        }
    }

    /// Distributed runs: the nodes this rank received per step beyond its owned ones (ghosts),
    /// averaged over the steps so far; `None` in a serial run.
    pub fn ghost_nodes_per_step(&self) -> Option<f64> {
        self.ranks
            .as_ref()
            .map(|o| o.ghost_nodes as f64 / o.steps.max(1) as f64)
    }

    /// Distributed runs: capsules this rank sent or received by migration so far.
    pub fn migrated(&self) -> Option<u64> {
        self.ranks.as_ref().map(|o| o.migrated)
    }

    /// Owner capsule of every node.
    pub fn owners(&self) -> &[u32] {
        &self.owner
    }

    /// The box of the contact search (periodicity, walls).
    pub fn contact_box(&self) -> &ContactBox {
        &self.contact_box
    }
}

/// A symmetric tensor as [xx, yy, zz, xy, xz, yz].
pub type Sym6 = [f64; 6];

/// The parts of one capsule's stresslet.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Stresslets {
    pub elastic: Sym6,
    pub viscous: Sym6,
    pub contact: Sym6,
}

/// −Σ_i (x_i − x_c) ⊗ f_i, symmetrised, as [xx, yy, zz, xy, xz, yz].
pub fn stresslet(x: &[[f64; 3]], f: &[[f64; 3]], centroid: [f64; 3]) -> Sym6 {
    let mut s = [[0.0; 3]; 3];
    for (p, phi) in x.iter().zip(f) {
        let d = [p[0] - centroid[0], p[1] - centroid[1], p[2] - centroid[2]];
        for a in 0..3 {
            for b in 0..3 {
                s[a][b] -= d[a] * phi[b];
            }
        }
    }
    let sym = |a: usize, b: usize| 0.5 * (s[a][b] + s[b][a]);
    [
        sym(0, 0),
        sym(1, 1),
        sym(2, 2),
        sym(0, 1),
        sym(0, 2),
        sym(1, 2),
    ]
}
