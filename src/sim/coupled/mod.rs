//! The coupled IB-LB time step (docs/design.md §4), in one place: the phase order is written
//! once, in [`Coupled::step`], and a body carries each phase out ([`Phases`]):
//!
//! 1. membrane forces from the current node positions (elastic + viscous);
//! 2. contact forces (node–node between capsules, node–wall; [`crate::contact`]) and the total
//!    nodal force ((elastic + viscous) + contact) + external;
//! 3. spread them onto the lattice, F(x) = Σ_i φ_i Δ(x_i − x) (the field is cleared first,
//!    only where it was written);
//! 4. LB collide and stream with that F;
//! 5. interpolate the velocity of the step (with the half-force correction) to every node;
//! 6. move it, x_i ← x_i + u(x_i) Δt (or by the semi-implicit viscous move);
//! 7. end the step (a distributed body migrates the capsules that changed slab).
//!
//! The bodies: [`serial`] (the whole lattice and every capsule in one process) and
//! [`distributed`] (the lattice split over ranks, each capsule owned by one rank, ghost nodes
//! and migration). A device backend is a third implementation of [`Phases`] over the same
//! [`State`]. [`Coupled::checked_step`] adds the per-step instability checks.

pub mod distributed;
pub mod serial;

use crate::contact::{ContactBox, ContactParams, ContactStats};
use crate::ibm::KernelKind;
use crate::ibm::{self, Grid, WallError};
pub use crate::membrane::self_mobility::{MoveStats, ViscousMove};
use crate::membrane::Capsules;
use crate::sim::stability::{check_nodes, node_outside, Instability, When};
use crate::solver::FluidSolver;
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
    /// The node move (phase 6), with the semi-implicit solve of a viscous membrane.
    pub move_nodes: f64,
    /// Distributed runs: the ghost-node costs, not counted in the phases above: packing,
    /// sending and merging the ghost nodes, sending back and placing their velocities, and
    /// migrating capsules.
    pub exchange: f64,
}

/// What both bodies step: the fluid, the capsules held and their per-node vectors.
pub struct State {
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
    /// Contact law and box; contact forces of the last step, separately (for the stresslet).
    pub contact: ContactParams,
    pub(crate) contact_box: ContactBox,
    pub(crate) owner: Vec<u32>,
    pub contact_forces: Vec<[f64; 3]>,
    /// The serial body's neighbour list of the contact ([`crate::contact::ContactList`]:
    /// bitwise the forces of a search at every step, rebuilt when a node has moved half
    /// its skin).
    pub contact_list: crate::contact::ContactList,
    /// What the last contact pass found.
    pub contact_stats: ContactStats,
    pub(crate) spread_buffers: ibm::SpreadBuffers,
    /// How nodes move when the membrane is viscous ([`ViscousMove`]; by default the
    /// semi-implicit move with `ibm.self_mobility_scale`'s default, as a run from a
    /// configuration gets it).
    pub viscous_move: ViscousMove,
    /// Whether the serial body spreads the forces inside the fluid's sweep
    /// ([`ibm::FusedSpread`], `ibm.fused_spreading`, on by default) instead of in a pass of
    /// its own before it; bitwise the same results.
    pub fused_spreading: bool,
    /// Whether every move is corrected to keep each capsule's reference volume
    /// (`ibm.volume_constraint`, [`crate::membrane::self_mobility::constrain_volume`]).
    pub volume_constraint: bool,
    /// Scratch of the semi-implicit move: the displacement of every node held.
    displacement: Vec<[f64; 3]>,
    /// What the semi-implicit moves of the capsules held did so far (solves, iterations, the
    /// most of one solve, early stops; `bench --config` reports them).
    pub move_stats: MoveStats,
}

/// How one body (a decomposition, a device) carries out the phases of [`Coupled::step`] on a
/// [`State`]. The phases are called in the module docs' order, once each per step. Phases
/// that exchange data between ranks return the seconds spent exchanging, which
/// [`PhaseTimes::exchange`] counts instead of the phase.
///
/// After [`Phases::replicate`] every capsule is held (outputs, checks and checkpoints read all
/// of them); a body that spreads capsules over ranks or keeps them on a device gathers them
/// there.
pub trait Phases: Send {
    /// Before the phases: checks that every stencil held stays between the walls and takes
    /// the capsules this body steps; returns the seconds spent exchanging (its time counts
    /// with the membrane forces).
    fn begin(&mut self, s: &mut State) -> Result<f64, WallError>;
    /// Phase 1.
    fn membrane_forces(&mut self, s: &mut State);
    /// Phase 2; returns the seconds spent exchanging.
    fn contact(&mut self, s: &mut State) -> f64;
    /// Phase 3.
    fn spread(&mut self, s: &mut State);
    /// Phase 4.
    fn fluid(&mut self, s: &mut State) {
        s.fluid.step();
    }
    /// Phase 5: `s.velocities` (and the contact forces) of every node held; returns the
    /// seconds spent exchanging.
    fn interpolate(&mut self, s: &mut State) -> f64;
    /// Phase 6.
    fn move_nodes(&mut self, s: &mut State) {
        s.move_nodes();
    }
    /// Phase 7; returns the seconds spent exchanging.
    fn end(&mut self, _s: &mut State) -> f64 {
        0.0
    }
    /// Makes every capsule held (collective in a distributed run).
    fn replicate(&mut self, _s: &mut State) {}
    /// Keeps only the capsules this body steps (after [`Phases::replicate`]).
    fn own(&mut self, _s: &mut State) {}
    /// Agrees between ranks on whether a node is bad, before the checks of a step
    /// ([`Coupled::agree_nodes`]).
    fn agree_nodes(&mut self, _s: &mut State) {}
    /// Whether the capsules are shared between ranks.
    fn is_distributed(&self) -> bool {
        false
    }
    /// Global indices of the capsules held, in the order `s.capsules` holds them.
    fn held(&self, s: &State) -> Vec<usize> {
        (0..s.capsules.len()).collect()
    }
    /// Nodes received per step beyond the owned ones (distributed runs).
    fn ghost_nodes_per_step(&self) -> Option<f64> {
        None
    }
    /// Capsules sent or received by migration so far (distributed runs).
    fn migrated(&self) -> Option<u64> {
        None
    }
}

/// Fluid plus capsules, advanced together: the [`State`] (read through `Deref`, so
/// `sys.capsules` is the state's) and the body that steps it.
pub struct Coupled {
    state: State,
    body: Box<dyn Phases>,
    /// Time spent in each phase since construction.
    pub times: PhaseTimes,
}

impl std::ops::Deref for Coupled {
    type Target = State;
    fn deref(&self) -> &State {
        &self.state
    }
}

impl std::ops::DerefMut for Coupled {
    fn deref_mut(&mut self) -> &mut State {
        &mut self.state
    }
}

impl Coupled {
    /// Fluid and capsules, with the body the fluid asks for: [`distributed::Distributed`] when
    /// the fluid is split between ranks, else [`serial::Serial`].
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
        let body: Box<dyn Phases> =
            match distributed::Distributed::new(crate::parallel::world(), &*fluid, &counts) {
                Some(d) => Box::new(d),
                None => Box::new(serial::Serial),
            };
        let state = State {
            fluid,
            capsules,
            grid,
            kernel,
            forces: vec![[0.0; 3]; n],
            velocities: vec![[0.0; 3]; n],
            node_force: vec![[0.0; 3]; owner.last().map_or(0, |&c| c as usize + 1)],
            contact,
            contact_box,
            owner,
            contact_forces: vec![[0.0; 3]; n],
            contact_list: crate::contact::ContactList::new(crate::contact::LIST_SKIN),
            contact_stats: ContactStats::default(),
            spread_buffers: ibm::SpreadBuffers::default(),
            viscous_move: crate::config::Ibm::default().viscous_move(),
            fused_spreading: true,
            volume_constraint: false,
            displacement: Vec::new(),
            move_stats: MoveStats::default(),
        };
        Self {
            state,
            body,
            times: PhaseTimes::default(),
        }
    }

    /// One coupled step: the phase order of the module docs, carried out by the body, each
    /// phase timed.
    pub fn step(&mut self) -> Result<(), WallError> {
        let (b, s) = (&mut self.body, &mut self.state);
        let t0 = Instant::now();
        let exchange_begin = b.begin(s)?;
        b.membrane_forces(s);
        let t1 = Instant::now();
        let exchange_contact = b.contact(s);
        let t2 = Instant::now();
        b.spread(s);
        let t3 = Instant::now();
        b.fluid(s);
        // (a device's step is asynchronous: wait for it, so that its time counts here)
        s.fluid.finish();
        let t4 = Instant::now();
        let exchange_back = b.interpolate(s);
        let t4m = Instant::now();
        b.move_nodes(s);
        let t5 = Instant::now();
        let exchange_end = b.end(s);
        let t = &mut self.times;
        t.membrane_forces += (t1 - t0).as_secs_f64() - exchange_begin;
        t.contact += (t2 - t1).as_secs_f64() - exchange_contact;
        t.spread += (t3 - t2).as_secs_f64();
        t.fluid += (t4 - t3).as_secs_f64();
        t.interpolate += (t4m - t4).as_secs_f64() - exchange_back;
        t.move_nodes += (t5 - t4m).as_secs_f64();
        t.exchange += exchange_begin + exchange_contact + exchange_back + exchange_end;
        Ok(())
    }

    /// One coupled step with its per-step checks: the ranks agree on bad nodes, every node is
    /// finite before the step, and every stencil stays between the walls (the step's own
    /// check); a failure is the [`Instability`] that says where and why (large, but made once
    /// per run, at its end).
    #[allow(clippy::result_large_err)]
    pub fn checked_step(&mut self, at: When) -> Result<(), Instability> {
        self.agree_nodes();
        check_nodes(self, at)?;
        self.step().map_err(|e| node_outside(self, &e, at))
    }

    /// Makes every capsule present on this rank (collective in a distributed run; nothing in a
    /// serial one): outputs, checks and checkpoints read all capsules. The next step keeps only
    /// the owned ones again.
    pub fn replicate(&mut self) {
        self.body.replicate(&mut self.state)
    }

    /// Keeps only the capsules this rank owns (after [`Coupled::replicate`]; no collective,
    /// nothing in a serial run).
    pub fn own(&mut self) {
        self.body.own(&mut self.state)
    }

    /// Whether the capsules are shared between ranks (the fluid is distributed).
    pub fn is_distributed(&self) -> bool {
        self.body.is_distributed()
    }

    /// Checks this rank's nodes (finite, stencils between the walls) and agrees with the other
    /// ranks; if any rank found a bad node, every rank gathers all capsules, so that the
    /// checks that follow ([`check_nodes`], [`State::check_inside`]) report the same node on
    /// all of them. Once per step; nothing in a serial run.
    pub fn agree_nodes(&mut self) {
        self.body.agree_nodes(&mut self.state)
    }

    /// Global indices of the capsules this rank holds, in the order `self.capsules` holds them:
    /// all of them (ascending) in a serial run and after [`Coupled::replicate`], else the owned
    /// ones.
    pub fn held(&self) -> Vec<usize> {
        self.body.held(&self.state)
    }

    /// Distributed runs: the nodes this rank received per step beyond its owned ones (ghosts),
    /// averaged over the steps so far; `None` in a serial run.
    pub fn ghost_nodes_per_step(&self) -> Option<f64> {
        self.body.ghost_nodes_per_step()
    }

    /// Distributed runs: capsules this rank sent or received by migration so far.
    pub fn migrated(&self) -> Option<u64> {
        self.body.migrated()
    }
}

impl State {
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
        if let ViscousMove::SelfMobility {
            scale,
            iterations,
            tolerance,
            two_step_mean,
        } = self.viscous_move
        {
            if self.capsules.model().viscosity.is_active() {
                let kernel = self.kernel;
                let n = self.capsules.num_nodes();
                self.displacement.resize(n, [0.0; 3]);
                let stats = self.capsules.self_mobility_moves(
                    1.0,
                    |p| scale * kernel.self_weight(p),
                    two_step_mean,
                    &mut self.velocities,
                    &mut self.displacement,
                    iterations,
                    tolerance,
                );
                self.move_stats = self.move_stats.merge(stats);
                std::mem::swap(&mut self.velocities, &mut self.displacement);
            }
        }
        if self.volume_constraint {
            self.capsules.constrain_volumes(&mut self.velocities);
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
