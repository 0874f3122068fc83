//! The distributed body of the coupled step (issue 8): capsules owned by ranks; each rank holds the capsules whose centroid lies in its
//! slab, computes their membrane forces and moves their nodes; the nodes near a slab are
//! shared with it as ghosts, every step, for contact, spreading and interpolation; a capsule
//! whose centroid crosses into another slab migrates there with its whole state.
//!
//! The phases of one step on rank r ([`super::Coupled::step`], carried out by [`Distributed`]):
//! 1. membrane forces of the owned capsules;
//! 2. every owned node is sent (global index, capsule, position, membrane and external force)
//!    to each rank whose slab its *zone* meets: the rows of its kernel stencil grown by
//!    m = ⌈δ0⌉ + 1 rows on both sides. A node whose stencil touches slab r then arrives at r
//!    together with every node within δ0 of it (their stencils' first rows differ by at most
//!    ⌈δ0⌉);
//!    Then r sorts what it received by global node index (the serial order) and computes the contact
//!    forces of those nodes ([`contact_forces_counted`], whose per-node sums run in node order
//!    and so do not depend on which other nodes are present). The ones whose stencils touch
//!    the slab are right; the others are not used. The contact statistics count the nodes whose
//!    stencil starts in the slab (each node on exactly one rank);
//! 3. r spreads the total forces onto its rows ([`FluidSolver::spread`]: each cell sums in the
//!    serial order);
//! 4. steps the fluid;
//! 5. interpolates the nodes whose stencils start in its slab
//!    ([`FluidSolver::interpolate_own`]); those velocities and contact forces go back to the
//!    nodes' owners;
//! 6. which move the nodes;
//! 7. a capsule whose centroid now lies in another slab is sent there.
//!
//! Every number is computed by the same arithmetic, in the same order, as in a serial run, so
//! distributed runs stay bitwise equal to serial ones.
//!
//! Outputs, stability checks and checkpoints work on all capsules: [`Phases::replicate`]
//! gathers them on every rank (at output times only) and the next step keeps only the owned
//! ones again ([`Phases::own`]). A bad node (non-finite, or a stencil through a wall) found by any rank makes all
//! ranks replicate before the checks, so they all report the same error at the same step.

use super::{Phases, State};
use crate::contact::{contact_forces_counted, PartialContactStats};
use crate::ibm::WallError;
use crate::membrane::capsules::retain_by;
use crate::membrane::{CapsulePart, CapsuleStats, MaxwellState, Sym2};
use crate::parallel::{Blocks, Comm};
use crate::solver::FluidSolver;
use std::sync::Arc;
use std::time::Instant;

/// Which capsules this rank holds, how to find the rank of any node or capsule, and the ghost
/// nodes of the step under way.
pub struct Distributed {
    comm: Arc<dyn Comm>,
    /// The blocks of the lattice, one per rank.
    blocks: Blocks,
    /// Global index of each capsule held, in the order of the container (ascending after
    /// [`Phases::replicate`] and [`Phases::own`]; migrants are appended).
    ids: Vec<usize>,
    /// Global index of the first node of every capsule (all of them), then the node count.
    node_base: Vec<usize>,
    /// Whether every capsule is held (after [`Phases::replicate`]; also at the start).
    replicated: bool,
    /// This rank's share of the last step's contact statistics.
    share: PartialContactStats,
    /// Set once this step's nodes were checked on all ranks ([`Phases::agree_nodes`]).
    agreed: bool,
    /// Nodes received beyond the owned ones (ghosts), summed over the owned steps, and those
    /// steps.
    pub ghost_nodes: u64,
    pub steps: u64,
    /// Capsules sent or received by migration so far.
    pub migrated: u64,
    /// The ghost nodes of this step, in global node order ([`Ghosts`]).
    ghosts: Ghosts,
}

/// The nodes this rank spreads and interpolates in one step (its own and its ghosts), in global
/// node order, from the contact phase to the interpolation.
#[derive(Default)]
struct Ghosts {
    /// Position of each node.
    positions: Vec<[f64; 3]>,
    /// Its total force ((elastic + viscous) + contact) + external.
    total: Vec<[f64; 3]>,
    /// Its contact force.
    contact: Vec<[f64; 3]>,
    /// The rank that sent it and the node's index there.
    origin: Vec<(usize, f64)>,
}

impl Distributed {
    /// The ownership of a fluid distributed over several ranks (`None` for a serial fluid):
    /// at first every rank holds every capsule (`capsules` of `node_counts` nodes each).
    pub fn new(
        comm: Option<Arc<dyn Comm>>,
        fluid: &dyn FluidSolver,
        node_counts: &[usize],
    ) -> Option<Self> {
        let comm = comm?;
        let blocks = fluid.blocks()?;
        debug_assert_eq!(blocks.block(comm.rank()), fluid.own_block());
        let mut node_base = vec![0];
        for n in node_counts {
            node_base.push(node_base.last().unwrap() + n);
        }
        Some(Self {
            comm,
            blocks,
            ids: (0..node_counts.len()).collect(),
            node_base,
            replicated: true,
            share: PartialContactStats::default(),
            agreed: false,
            ghost_nodes: 0,
            steps: 0,
            migrated: 0,
            ghosts: Ghosts::default(),
        })
    }

    /// The rank owning a capsule with these nodes: the one holding the row and plane of the
    /// mean node position (y wrapped into the box; z wrapped too when it is periodic, else
    /// the plane below it, clamped to the lattice).
    fn owner_of(&self, x: &[[f64; 3]], grid: &crate::ibm::Grid) -> usize {
        let [_, ny, nz] = grid.size;
        let n = x.len() as f64;
        let cy = x.iter().map(|p| p[1]).sum::<f64>() / n;
        let cz = x.iter().map(|p| p[2]).sum::<f64>() / n;
        let row = (cy.rem_euclid(ny as f64).floor() as usize).min(ny - 1);
        let plane = if grid.periodic_z {
            (cz.rem_euclid(nz as f64).floor() as usize).min(nz - 1)
        } else {
            cz.floor().clamp(0.0, (nz - 1) as f64) as usize
        };
        self.blocks.owner(row, plane)
    }
}

/// One capsule with what it carries between steps and what the outputs read of the last one.
struct Record {
    id: usize,
    part: CapsulePart,
    node_force: [f64; 3],
    forces: Vec<[f64; 3]>,
    velocities: Vec<[f64; 3]>,
    contact: Vec<[f64; 3]>,
}

fn push3(out: &mut Vec<f64>, v: &[[f64; 3]]) {
    for p in v {
        out.extend_from_slice(p);
    }
}

fn take3(data: &[f64], at: &mut usize, n: usize) -> Vec<[f64; 3]> {
    let v = data[*at..*at + 3 * n]
        .chunks_exact(3)
        .map(|c| [c[0], c[1], c[2]])
        .collect();
    *at += 3 * n;
    v
}

impl Record {
    /// Appends the record to `out` as f64 values (copied bit for bit).
    fn encode(&self, out: &mut Vec<f64>) {
        let p = &self.part;
        out.extend_from_slice(&[
            self.id as f64,
            p.template as f64,
            p.positions.len() as f64,
            p.states.len() as f64,
            p.hinges.len() as f64,
        ]);
        for v in [
            &p.positions,
            &p.elastic,
            &p.viscous,
            &p.slip,
            &p.last_interpolated,
        ] {
            push3(out, v);
        }
        for s in &p.states {
            out.extend_from_slice(&s.s_m.to_array());
            out.extend_from_slice(&s.c_prev.to_array());
        }
        out.extend_from_slice(p.hinges.as_flattened());
        let st = &p.stats;
        out.extend_from_slice(&[
            st.volume,
            st.area,
            st.elastic_energy,
            st.volume_energy,
            st.area_energy,
            st.bending_energy,
        ]);
        out.extend_from_slice(&self.node_force);
        for v in [&self.forces, &self.velocities, &self.contact] {
            push3(out, v);
        }
    }

    /// The records of a buffer of [`Record::encode`]d ones.
    fn decode_all(data: &[f64]) -> Vec<Record> {
        let mut out = Vec::new();
        let mut at = 0;
        while at < data.len() {
            let h = &data[at..at + 5];
            let (id, template, n, f, nh) = (
                h[0] as usize,
                h[1] as usize,
                h[2] as usize,
                h[3] as usize,
                h[4] as usize,
            );
            at += 5;
            let positions = take3(data, &mut at, n);
            let elastic = take3(data, &mut at, n);
            let viscous = take3(data, &mut at, n);
            let slip = take3(data, &mut at, n);
            let last_interpolated = take3(data, &mut at, n);
            let states = data[at..at + 6 * f]
                .chunks_exact(6)
                .map(|c| MaxwellState {
                    s_m: Sym2::from_array([c[0], c[1], c[2]]),
                    c_prev: Sym2::from_array([c[3], c[4], c[5]]),
                })
                .collect();
            at += 6 * f;
            let hinges = data[at..at + 2 * nh]
                .chunks_exact(2)
                .map(|c| [c[0], c[1]])
                .collect();
            at += 2 * nh;
            let s = &data[at..at + 6];
            let stats = CapsuleStats {
                volume: s[0],
                area: s[1],
                elastic_energy: s[2],
                volume_energy: s[3],
                area_energy: s[4],
                bending_energy: s[5],
            };
            at += 6;
            let node_force = [data[at], data[at + 1], data[at + 2]];
            at += 3;
            let forces = take3(data, &mut at, n);
            let velocities = take3(data, &mut at, n);
            let contact = take3(data, &mut at, n);
            out.push(Record {
                id,
                part: CapsulePart {
                    template,
                    positions,
                    elastic,
                    viscous,
                    slip,
                    last_interpolated,
                    states,
                    hinges,
                    stats,
                },
                node_force,
                forces,
                velocities,
                contact,
            });
        }
        out
    }
}

impl Distributed {
    /// The record of held capsule `c`.
    fn record(&self, s: &State, c: usize) -> Record {
        let r = s.capsules.node_range(c);
        Record {
            id: self.ids[c],
            part: s.capsules.part(c),
            node_force: s.node_force[c],
            forces: s.forces[r.clone()].to_vec(),
            velocities: s.velocities[r.clone()].to_vec(),
            contact: s.contact_forces[r].to_vec(),
        }
    }

    /// Makes `records` (ascending ids) the capsules held.
    fn hold(&mut self, s: &mut State, records: Vec<Record>) {
        let mut ids = Vec::with_capacity(records.len());
        let (mut forces, mut velocities, mut contact, mut owner, mut node_force) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut parts = Vec::with_capacity(records.len());
        for (c, r) in records.into_iter().enumerate() {
            ids.push(r.id);
            owner.extend(std::iter::repeat_n(c as u32, r.forces.len()));
            forces.extend(r.forces);
            velocities.extend(r.velocities);
            contact.extend(r.contact);
            node_force.push(r.node_force);
            parts.push(r.part);
        }
        s.capsules = s
            .capsules
            .with_parts(parts)
            .expect("capsule records are complete");
        s.forces = forces;
        s.velocities = velocities;
        s.contact_forces = contact;
        s.owner = owner;
        s.node_force = node_force;
        self.ids = ids;
    }

    /// Sends every capsule whose centroid left this rank's slab to its new owner (collective).
    /// The others stay where they are in the container (the order of the held capsules does
    /// not enter any result: ghost lists are sorted by global node index, gathers by capsule),
    /// arrivals are appended.
    fn migrate(&mut self, s: &mut State) {
        let (me, size) = (self.comm.rank(), self.comm.size());
        let mut sends = vec![Vec::new(); size];
        let mut keep = vec![true; s.capsules.len()];
        for (c, k) in keep.iter_mut().enumerate() {
            let to = self.owner_of(&s.capsules.positions()[s.capsules.node_range(c)], &s.grid);
            if to != me {
                self.record(s, c).encode(&mut sends[to]);
                *k = false;
            }
        }
        let arrived = self.comm.all_to_all(sends);
        let mut migrated = keep.iter().filter(|&&k| !k).count();
        if migrated > 0 {
            let node_keep: Vec<bool> = (0..keep.len())
                .flat_map(|c| std::iter::repeat_n(keep[c], s.capsules.node_range(c).len()))
                .collect();
            s.capsules.retain(&keep);
            for v in [&mut s.forces, &mut s.velocities, &mut s.contact_forces] {
                retain_by(v, &node_keep);
            }
            retain_by(&mut s.node_force, &keep);
            retain_by(&mut self.ids, &keep);
        }
        for r in arrived.iter().flat_map(|b| Record::decode_all(b)) {
            s.capsules
                .push_part(r.part)
                .expect("capsule records are complete");
            s.forces.extend(r.forces);
            s.velocities.extend(r.velocities);
            s.contact_forces.extend(r.contact);
            s.node_force.push(r.node_force);
            self.ids.push(r.id);
            migrated += 1;
        }
        if migrated > 0 {
            s.owner.clear();
            for c in 0..s.capsules.len() {
                let n = s.capsules.node_range(c).len();
                s.owner.extend(std::iter::repeat_n(c as u32, n));
            }
        }
        self.migrated += migrated as u64;
    }

    /// Step 2's sends: every owned node, to each rank whose slab its zone meets.
    fn ghost_sends(&self, s: &State) -> Vec<Vec<f64>> {
        let size = self.comm.size();
        let ny = s.grid.size[1];
        let k = s.kernel;
        let width = k.span(0.25).1 as i64;
        let margin = s.contact.range.ceil() as i64 + 1;
        let mut sends: Vec<Vec<f64>> = (0..size)
            .map(|_| Vec::with_capacity(GHOST * s.capsules.num_nodes() / size.min(2)))
            .collect();
        let (nz, periodic_z) = (s.grid.size[2], s.grid.periodic_z);
        let (mut to, mut ys, mut zs) = (Vec::new(), Vec::new(), Vec::new());
        for c in 0..s.capsules.len() {
            let id = self.ids[c];
            let r = s.capsules.node_range(c);
            let local = r.start;
            let g = s.node_force[c];
            let x = &s.capsules.positions()[r.clone()];
            let (e, v) = (
                &s.capsules.elastic_forces()[r.clone()],
                &s.capsules.viscous_forces()[r],
            );
            for i in 0..x.len() {
                // The y- and z-slabs the zone meets, then their blocks.
                let first = k.span(x[i][1]).0;
                ys.clear();
                for y in first - margin..first + width + margin {
                    let s = self.blocks.y.owner(y.rem_euclid(ny as i64) as usize);
                    if !ys.contains(&s) {
                        ys.push(s);
                    }
                }
                let first = k.span(x[i][2]).0;
                zs.clear();
                for z in first - margin..first + width + margin {
                    let z = if periodic_z {
                        z.rem_euclid(nz as i64)
                    } else if (0..nz as i64).contains(&z) {
                        z
                    } else {
                        continue;
                    };
                    let s = self.blocks.z.owner(z as usize);
                    if !zs.contains(&s) {
                        zs.push(s);
                    }
                }
                to.clear();
                for &iz in &zs {
                    for &iy in &ys {
                        to.push(self.blocks.rank_at(iy, iz));
                    }
                }
                let m = [e[i][0] + v[i][0], e[i][1] + v[i][1], e[i][2] + v[i][2]];
                let rec = [
                    (self.node_base[id] + i) as f64,
                    id as f64,
                    x[i][0],
                    x[i][1],
                    x[i][2],
                    m[0],
                    m[1],
                    m[2],
                    g[0],
                    g[1],
                    g[2],
                    (local + i) as f64,
                ];
                for &q in &to {
                    sends[q].extend_from_slice(&rec);
                }
            }
        }
        sends
    }
}

/// Values sent per ghost node: global node, capsule, position, membrane force (elastic +
/// viscous), external force, the node's index on its owner.
const GHOST: usize = 12;
/// Values sent back per node: its index on the owner, velocity, contact force.
const BACK: usize = 7;

impl Phases for Distributed {
    /// The nodes were agreed on ([`Phases::agree_nodes`]): unless the capsules are gathered
    /// (for outputs, or because some rank found a bad node), every node held here passed
    /// already. Then only the owned capsules are kept. The agreement (a collective) counts as
    /// exchange time.
    fn begin(&mut self, s: &mut State) -> Result<f64, WallError> {
        let t0 = Instant::now();
        self.agree_nodes(s);
        let exchange = t0.elapsed().as_secs_f64();
        if self.replicated {
            s.check_inside()?;
        }
        self.agreed = false;
        self.own(s);
        Ok(exchange)
    }

    fn membrane_forces(&mut self, s: &mut State) {
        s.capsules.compute_forces(1.0);
    }

    /// Sends the ghosts (step 2), merges what arrived in global node order with its capsules
    /// numbered densely in that order, and computes their contact and total forces.
    fn contact(&mut self, s: &mut State) -> f64 {
        let t0 = Instant::now();
        let got = self.comm.all_to_all(self.ghost_sends(s));
        // Each sender's nodes come in ascending order: the stable sort merges these runs.
        let mut keyed: Vec<(u64, usize, &[f64])> = got
            .iter()
            .enumerate()
            .flat_map(|(from, b)| b.chunks_exact(GHOST).map(move |g| (g[0] as u64, from, g)))
            .collect();
        keyed.sort_by_key(|e| e.0);
        let n = keyed.len();
        let g = &mut self.ghosts;
        g.positions = keyed.iter().map(|(_, _, x)| [x[2], x[3], x[4]]).collect();
        g.origin = keyed.iter().map(|(_, from, x)| (*from, x[11])).collect();
        let mut cap = Vec::with_capacity(n);
        let mut dense = 0u32;
        for (i, (_, _, x)) in keyed.iter().enumerate() {
            if i > 0 && x[1] != keyed[i - 1].2[1] {
                dense += 1;
            }
            cap.push(dense);
        }
        // Packing, sending and merging the ghosts count as exchange time.
        let exchange = t0.elapsed().as_secs_f64();
        let block = s.fluid.own_block();
        let home: Vec<bool> = g
            .positions
            .iter()
            .map(|p| crate::ibm::starts_in(&s.grid, s.kernel, p, &block))
            .collect();
        g.contact = vec![[0.0; 3]; n];
        self.share = contact_forces_counted(
            &g.positions,
            &cap,
            &s.contact_box,
            &s.contact,
            &mut g.contact,
            |i| home[i],
        );
        // The sum of `State::sum_forces`: ((elastic + viscous) + contact) + external.
        g.total = keyed
            .iter()
            .zip(&g.contact)
            .map(|((_, _, x), kf)| std::array::from_fn(|a| x[5 + a] + kf[a] + x[8 + a]))
            .collect();
        exchange
    }

    fn spread(&mut self, s: &mut State) {
        let g = &self.ghosts;
        s.fluid.spread(
            &mut s.spread_buffers,
            &s.grid,
            s.kernel,
            &g.positions,
            &g.total,
        );
    }

    /// Interpolates the nodes whose stencils start in this slab, and sends their velocities
    /// and contact forces back to the nodes' owners.
    fn interpolate(&mut self, s: &mut State) -> f64 {
        let g = &self.ghosts;
        let n = g.positions.len();
        let mut vel = vec![[0.0; 3]; n];
        let mine = s
            .fluid
            .interpolate_own(&s.grid, s.kernel, &g.positions, &mut vel);
        let tb = Instant::now();
        let mut backs = vec![Vec::new(); self.comm.size()];
        for &i in &mine {
            let (from, local) = g.origin[i];
            let (u, k) = (vel[i], g.contact[i]);
            backs[from].extend_from_slice(&[local, u[0], u[1], u[2], k[0], k[1], k[2]]);
        }
        let back = self.comm.all_to_all(backs);
        let mut filled = 0;
        for b in back.iter().flat_map(|b| b.chunks_exact(BACK)) {
            let l = b[0] as usize;
            s.velocities[l] = [b[1], b[2], b[3]];
            s.contact_forces[l] = [b[4], b[5], b[6]];
            filled += 1;
        }
        assert_eq!(
            filled,
            s.capsules.num_nodes(),
            "every owned node interpolated by exactly one rank"
        );
        // Packing, sending and placing the velocities count as exchange time.
        let exchange = tb.elapsed().as_secs_f64();
        s.sum_forces();
        let owned = s.capsules.num_nodes();
        self.ghost_nodes += (n - owned.min(n)) as u64;
        self.steps += 1;
        exchange
    }

    /// Capsules whose centroid moved to another slab (step 7).
    fn end(&mut self, s: &mut State) -> f64 {
        let t0 = Instant::now();
        self.migrate(s);
        t0.elapsed().as_secs_f64()
    }

    /// Gathers every capsule on every rank (collective; nothing happens when they are held
    /// already), with the contact statistics of the last step.
    fn replicate(&mut self, s: &mut State) {
        if self.replicated {
            return;
        }
        let mut buf = Vec::new();
        for c in 0..s.capsules.len() {
            self.record(s, c).encode(&mut buf);
        }
        let sh = self.share;
        let shares = self
            .comm
            .all_gather(&[sh.pair_ends as f64, sh.min_gap, sh.wall_nodes as f64]);
        let mut all: Vec<Record> = self
            .comm
            .all_gather(&buf)
            .iter()
            .flat_map(|b| Record::decode_all(b))
            .collect();
        all.sort_by_key(|r| r.id);
        debug_assert!(all.iter().enumerate().all(|(k, r)| r.id == k));
        s.contact_stats = shares
            .iter()
            .map(|v| PartialContactStats {
                pair_ends: v[0] as usize,
                min_gap: v[1],
                wall_nodes: v[2] as usize,
            })
            .fold(PartialContactStats::default(), PartialContactStats::combine)
            .finish();
        self.hold(s, all);
        self.replicated = true;
    }

    /// Keeps only the capsules this rank owns (after [`Phases::replicate`]; no collective).
    fn own(&mut self, s: &mut State) {
        if !self.replicated {
            return;
        }
        let me = self.comm.rank();
        let keep: Vec<Record> = (0..s.capsules.len())
            .filter(|&c| {
                self.owner_of(&s.capsules.positions()[s.capsules.node_range(c)], &s.grid) == me
            })
            .map(|c| self.record(s, c))
            .collect();
        self.hold(s, keep);
        self.replicated = false;
    }

    fn agree_nodes(&mut self, s: &mut State) {
        if self.replicated || self.agreed {
            return;
        }
        let bad = s
            .capsules
            .positions()
            .iter()
            .any(|p| !p.iter().all(|v| v.is_finite()))
            || s.check_inside().is_err();
        if self.comm.max_i64(bad as i64) != 0 {
            self.replicate(s);
        }
        self.agreed = true;
    }

    fn is_distributed(&self) -> bool {
        true
    }

    fn held(&self, _s: &State) -> Vec<usize> {
        self.ids.clone()
    }

    fn ghost_nodes_per_step(&self) -> Option<f64> {
        Some(self.ghost_nodes as f64 / self.steps.max(1) as f64)
    }

    fn migrated(&self) -> Option<u64> {
        Some(self.migrated)
    }
}
