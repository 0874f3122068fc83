//! Capsules owned by ranks (issue 8): each rank holds the capsules whose centroid lies in its
//! slab, computes their membrane forces and moves their nodes; the nodes near a slab are
//! shared with it as ghosts, every step, for contact, spreading and interpolation; a capsule
//! whose centroid crosses into another slab migrates there with its whole state.
//!
//! One step on rank r ([`step_owned`]):
//! 1. membrane forces of the owned capsules;
//! 2. every owned node is sent (global index, capsule, position, membrane and external force)
//!    to each rank whose slab its *zone* meets: the rows of its kernel stencil grown by
//!    m = ⌈δ0⌉ + 1 rows on both sides. A node whose stencil touches slab r then arrives at r
//!    together with every node within δ0 of it (their stencils' first rows differ by at most
//!    ⌈δ0⌉);
//! 3. r sorts what it received by global node index (the serial order) and computes the contact
//!    forces of those nodes ([`contact_forces_counted`], whose per-node sums run in node order
//!    and so do not depend on which other nodes are present). The ones whose stencils touch
//!    the slab are right; the others are not used. The contact statistics count the nodes whose
//!    stencil starts in the slab (each node on exactly one rank);
//! 4. r spreads the total forces onto its rows ([`FluidSolver::spread`]: each cell sums in the
//!    serial order), steps the fluid, and interpolates the nodes whose stencils start in its
//!    slab ([`FluidSolver::interpolate_own`]);
//! 5. those velocities and contact forces go back to the nodes' owners, which move the nodes;
//! 6. a capsule whose centroid now lies in another slab is sent there.
//!
//! Every number is computed by the same arithmetic, in the same order, as in a serial run, so
//! distributed runs stay bitwise equal to serial ones.
//!
//! Outputs, stability checks and checkpoints work on all capsules: [`replicate`] gathers them
//! on every rank (at output times only) and the next step keeps only the owned ones again
//! ([`own`]). A bad node (non-finite, or a stencil through a wall) found by any rank makes all
//! ranks replicate before the checks, so they all report the same error at the same step.

use crate::contact::{contact_forces_counted, PartialContactStats};
use crate::membrane::capsules::retain_by;
use crate::membrane::{CapsulePart, CapsuleStats, MaxwellState, Sym2};
use crate::parallel::{Blocks, Comm};
use crate::sim::coupled::Coupled;
use crate::sim::FluidSolver;
use std::sync::Arc;
use std::time::Instant;

/// Which capsules this rank holds, and how to find the rank of any node or capsule.
pub struct Ownership {
    pub(crate) comm: Arc<dyn Comm>,
    /// The blocks of the lattice, one per rank.
    blocks: Blocks,
    /// Global index of each capsule held, in the order of the container (ascending after
    /// [`replicate`] and [`own`]; migrants are appended).
    pub(crate) ids: Vec<usize>,
    /// Global index of the first node of every capsule (all of them), then the node count.
    node_base: Vec<usize>,
    /// Whether every capsule is held (after [`replicate`]; also at the start).
    pub(crate) replicated: bool,
    /// This rank's share of the last step's contact statistics.
    share: PartialContactStats,
    /// Set once this step's nodes were checked on all ranks ([`Coupled::agree_nodes`]).
    pub(crate) agreed: bool,
    /// Nodes received beyond the owned ones (ghosts), summed over the owned steps, and those
    /// steps.
    pub ghost_nodes: u64,
    pub steps: u64,
    /// Capsules sent or received by migration so far.
    pub migrated: u64,
}

impl Ownership {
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
        ]);
        for v in [&p.positions, &p.elastic, &p.viscous] {
            push3(out, v);
        }
        for s in &p.states {
            out.extend_from_slice(&s.s_m.to_array());
            out.extend_from_slice(&s.c_prev.to_array());
        }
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
            let h = &data[at..at + 4];
            let (id, template, n, f) = (h[0] as usize, h[1] as usize, h[2] as usize, h[3] as usize);
            at += 4;
            let positions = take3(data, &mut at, n);
            let elastic = take3(data, &mut at, n);
            let viscous = take3(data, &mut at, n);
            let states = data[at..at + 6 * f]
                .chunks_exact(6)
                .map(|c| MaxwellState {
                    s_m: Sym2::from_array([c[0], c[1], c[2]]),
                    c_prev: Sym2::from_array([c[3], c[4], c[5]]),
                })
                .collect();
            at += 6 * f;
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
                    states,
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

/// The record of held capsule `c`.
fn record(sys: &Coupled, c: usize) -> Record {
    let r = sys.capsules.node_range(c);
    Record {
        id: sys.ranks.as_ref().map_or(c, |o| o.ids[c]),
        part: sys.capsules.part(c),
        node_force: sys.node_force[c],
        forces: sys.forces[r.clone()].to_vec(),
        velocities: sys.velocities[r.clone()].to_vec(),
        contact: sys.contact_forces[r].to_vec(),
    }
}

/// Makes `records` (ascending ids) the capsules held.
fn hold(sys: &mut Coupled, records: Vec<Record>) {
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
    sys.capsules = sys
        .capsules
        .with_parts(parts)
        .expect("capsule records are complete");
    sys.forces = forces;
    sys.velocities = velocities;
    sys.contact_forces = contact;
    sys.owner = owner;
    sys.node_force = node_force;
    sys.ranks.as_mut().expect("distributed").ids = ids;
}

/// Gathers every capsule on every rank (collective; nothing happens in a serial run or when
/// they are held already), with the contact statistics of the last step.
pub fn replicate(sys: &mut Coupled) {
    let Some(o) = &sys.ranks else { return };
    if o.replicated {
        return;
    }
    let mut buf = Vec::new();
    for c in 0..sys.capsules.len() {
        record(sys, c).encode(&mut buf);
    }
    let s = o.share;
    let shares = o
        .comm
        .all_gather(&[s.pair_ends as f64, s.min_gap, s.wall_nodes as f64]);
    let mut all: Vec<Record> = o
        .comm
        .all_gather(&buf)
        .iter()
        .flat_map(|b| Record::decode_all(b))
        .collect();
    all.sort_by_key(|r| r.id);
    debug_assert!(all.iter().enumerate().all(|(k, r)| r.id == k));
    sys.contact_stats = shares
        .iter()
        .map(|v| PartialContactStats {
            pair_ends: v[0] as usize,
            min_gap: v[1],
            wall_nodes: v[2] as usize,
        })
        .fold(PartialContactStats::default(), PartialContactStats::combine)
        .finish();
    hold(sys, all);
    sys.ranks.as_mut().expect("distributed").replicated = true;
}

/// Keeps only the capsules this rank owns (after [`replicate`]; no collective).
pub fn own(sys: &mut Coupled) {
    let Some(o) = &sys.ranks else { return };
    if !o.replicated {
        return;
    }
    let me = o.comm.rank();
    let keep: Vec<Record> = (0..sys.capsules.len())
        .filter(|&c| {
            o.owner_of(
                &sys.capsules.positions()[sys.capsules.node_range(c)],
                &sys.grid,
            ) == me
        })
        .map(|c| record(sys, c))
        .collect();
    hold(sys, keep);
    sys.ranks.as_mut().expect("distributed").replicated = false;
}

/// Sends every capsule whose centroid left this rank's slab to its new owner (collective). The
/// others stay where they are in the container (the order of the held capsules does not enter
/// any result: ghost lists are sorted by global node index, gathers by capsule), arrivals are
/// appended.
fn migrate(sys: &mut Coupled) {
    let o = sys.ranks.as_ref().expect("distributed");
    let (me, size) = (o.comm.rank(), o.comm.size());
    let mut sends = vec![Vec::new(); size];
    let mut keep = vec![true; sys.capsules.len()];
    for (c, k) in keep.iter_mut().enumerate() {
        let to = o.owner_of(
            &sys.capsules.positions()[sys.capsules.node_range(c)],
            &sys.grid,
        );
        if to != me {
            record(sys, c).encode(&mut sends[to]);
            *k = false;
        }
    }
    let arrived = o.comm.all_to_all(sends);
    let mut migrated = keep.iter().filter(|&&k| !k).count();
    if migrated > 0 {
        let node_keep: Vec<bool> = (0..keep.len())
            .flat_map(|c| std::iter::repeat_n(keep[c], sys.capsules.node_range(c).len()))
            .collect();
        sys.capsules.retain(&keep);
        for v in [
            &mut sys.forces,
            &mut sys.velocities,
            &mut sys.contact_forces,
        ] {
            retain_by(v, &node_keep);
        }
        retain_by(&mut sys.node_force, &keep);
        retain_by(&mut sys.ranks.as_mut().expect("distributed").ids, &keep);
    }
    for r in arrived.iter().flat_map(|b| Record::decode_all(b)) {
        sys.capsules
            .push_part(r.part)
            .expect("capsule records are complete");
        sys.forces.extend(r.forces);
        sys.velocities.extend(r.velocities);
        sys.contact_forces.extend(r.contact);
        sys.node_force.push(r.node_force);
        sys.ranks.as_mut().expect("distributed").ids.push(r.id);
        migrated += 1;
    }
    if migrated > 0 {
        sys.owner.clear();
        for c in 0..sys.capsules.len() {
            let n = sys.capsules.node_range(c).len();
            sys.owner.extend(std::iter::repeat_n(c as u32, n));
        }
    }
    sys.ranks.as_mut().expect("distributed").migrated += migrated as u64;
}

/// Values sent per ghost node: global node, capsule, position, membrane force (elastic +
/// viscous), external force, the node's index on its owner.
const GHOST: usize = 12;
/// Values sent back per node: its index on the owner, velocity, contact force.
const BACK: usize = 7;

/// One coupled step with capsules owned by ranks (module docs). The nodes were checked.
pub fn step_owned(sys: &mut Coupled) {
    own(sys);
    let t0 = Instant::now();
    sys.capsules.compute_forces(1.0);
    let tc = Instant::now();
    let o = sys.ranks.as_ref().expect("distributed");
    let (size, ny) = (o.comm.size(), sys.grid.size[1]);
    let k = sys.kernel;
    let width = k.span(0.25).1 as i64;
    let margin = sys.contact.range.ceil() as i64 + 1;
    // 2. Ghost nodes to every rank whose slab their zone meets.
    let mut sends: Vec<Vec<f64>> = (0..size)
        .map(|_| Vec::with_capacity(GHOST * sys.capsules.num_nodes() / size.min(2)))
        .collect();
    let (nz, periodic_z) = (sys.grid.size[2], sys.grid.periodic_z);
    let (mut to, mut ys, mut zs) = (Vec::new(), Vec::new(), Vec::new());
    for c in 0..sys.capsules.len() {
        let id = o.ids[c];
        let r = sys.capsules.node_range(c);
        let local = r.start;
        let g = sys.node_force[c];
        let x = &sys.capsules.positions()[r.clone()];
        let (e, v) = (
            &sys.capsules.elastic_forces()[r.clone()],
            &sys.capsules.viscous_forces()[r],
        );
        for i in 0..x.len() {
            // The y- and z-slabs the zone meets, then their blocks.
            let first = k.span(x[i][1]).0;
            ys.clear();
            for y in first - margin..first + width + margin {
                let s = o.blocks.y.owner(y.rem_euclid(ny as i64) as usize);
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
                let s = o.blocks.z.owner(z as usize);
                if !zs.contains(&s) {
                    zs.push(s);
                }
            }
            to.clear();
            for &iz in &zs {
                for &iy in &ys {
                    to.push(o.blocks.rank_at(iy, iz));
                }
            }
            let m = [e[i][0] + v[i][0], e[i][1] + v[i][1], e[i][2] + v[i][2]];
            let rec = [
                (o.node_base[id] + i) as f64,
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
    let got = o.comm.all_to_all(sends);
    // 3. The ghosts in global node order, with their capsules numbered densely in that order.
    // Each sender's nodes come in ascending order: the stable sort merges these runs.
    let mut keyed: Vec<(u64, usize, &[f64])> = got
        .iter()
        .enumerate()
        .flat_map(|(from, b)| b.chunks_exact(GHOST).map(move |g| (g[0] as u64, from, g)))
        .collect();
    keyed.sort_by_key(|e| e.0);
    let list: Vec<(usize, &[f64])> = keyed.into_iter().map(|(_, f, g)| (f, g)).collect();
    let n = list.len();
    let pos: Vec<[f64; 3]> = list.iter().map(|(_, g)| [g[2], g[3], g[4]]).collect();
    let mut cap = Vec::with_capacity(n);
    let mut dense = 0u32;
    for (i, (_, g)) in list.iter().enumerate() {
        if i > 0 && g[1] != list[i - 1].1[1] {
            dense += 1;
        }
        cap.push(dense);
    }
    // Packing, sending and merging the ghosts count as exchange time.
    let exchange_out = tc.elapsed().as_secs_f64();
    let block = sys.fluid.own_block();
    let home: Vec<bool> = pos
        .iter()
        .map(|p| crate::ibm::starts_in(&sys.grid, k, p, &block))
        .collect();
    let mut contact = vec![[0.0; 3]; n];
    let share = contact_forces_counted(
        &pos,
        &cap,
        &sys.contact_box,
        &sys.contact,
        &mut contact,
        |i| home[i],
    );
    // The sum of `Coupled::sum_forces`: ((elastic + viscous) + contact) + external.
    let total: Vec<[f64; 3]> = list
        .iter()
        .zip(&contact)
        .map(|((_, g), kf)| std::array::from_fn(|a| g[5 + a] + kf[a] + g[8 + a]))
        .collect();
    let t1 = Instant::now();
    // 4. Spread, step, interpolate.
    sys.fluid
        .spread(&mut sys.spread_buffers, &sys.grid, k, &pos, &total);
    let t2 = Instant::now();
    sys.fluid.step();
    let t3 = Instant::now();
    let mut vel = vec![[0.0; 3]; n];
    let mine = sys.fluid.interpolate_own(&sys.grid, k, &pos, &mut vel);
    // 5. Velocities and contact forces back to the owners.
    let tb = Instant::now();
    let mut backs = vec![Vec::new(); size];
    for &i in &mine {
        let (from, g) = list[i];
        backs[from].extend_from_slice(&[
            g[11],
            vel[i][0],
            vel[i][1],
            vel[i][2],
            contact[i][0],
            contact[i][1],
            contact[i][2],
        ]);
    }
    let o = sys.ranks.as_ref().expect("distributed");
    let back = o.comm.all_to_all(backs);
    let mut filled = 0;
    for b in back.iter().flat_map(|b| b.chunks_exact(BACK)) {
        let l = b[0] as usize;
        sys.velocities[l] = [b[1], b[2], b[3]];
        sys.contact_forces[l] = [b[4], b[5], b[6]];
        filled += 1;
    }
    assert_eq!(
        filled,
        sys.capsules.num_nodes(),
        "every owned node interpolated by exactly one rank"
    );
    // Packing, sending and placing the velocities count as exchange time.
    let exchange_back = tb.elapsed().as_secs_f64();
    sys.sum_forces();
    sys.move_nodes();
    let owned = sys.capsules.num_nodes();
    let o = sys.ranks.as_mut().expect("distributed");
    o.share = share;
    o.ghost_nodes += (n - owned.min(n)) as u64;
    o.steps += 1;
    // 6. Capsules whose centroid moved to another slab.
    let tm = Instant::now();
    migrate(sys);
    let t4 = Instant::now();
    let exchange = exchange_out + exchange_back + (t4 - tm).as_secs_f64();
    let t = &mut sys.times;
    t.membrane_forces += (tc - t0).as_secs_f64();
    t.contact += (t1 - tc).as_secs_f64() - exchange_out;
    t.spread += (t2 - t1).as_secs_f64();
    t.fluid += (t3 - t2).as_secs_f64();
    t.interpolate += (tm - t3).as_secs_f64() - exchange_back;
    t.exchange += exchange;
}
