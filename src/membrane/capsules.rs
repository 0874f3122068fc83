//! All capsules of a run: flat node arrays, per-capsule ranges, shared reference topology, and
//! the parallel, thread-count-independent membrane force pass (docs/design.md §3, §6).
//!
//! Layout: node positions of every capsule in one `Vec<[f64; 3]>`, capsule c owning nodes
//! `node_range(c)`; two force arrays of the same length, **elastic** (hyperelastic law + volume
//! penalty + optional area penalty) and **viscous** (Maxwell branch), kept apart because the
//! particle stress is reported for each. Capsule c owns faces `face_range(c)` (for per-face
//! output); its Maxwell states are stored in blocks of `LANES` faces (structure of arrays, see
//! [`MaxwellLanes`]). Capsules made from the same mesh share one [`Template`] (faces + reference
//! geometry, also pre-grouped in `LANES` blocks) through an `Arc`.
//!
//! The force loop ([`super::force_pass`]) takes `LANES` = 8 faces at a time: it gathers their corners into
//! [`super::tensor::Lanes`] values, runs the per-face mathematics (the same generic functions as for one
//! face: [`deformation_gradient`], the law, [`super::maxwell_viscosity::maxwell_update`], [`super::law::pk1_to_nodal_forces`]) on all
//! lanes at once, which the compiler vectorises, and scatters the nodal forces in face order.
//!
//! Determinism: [`Capsules::compute_forces`] runs in parallel over capsules (rayon); each
//! capsule is computed by one thread in a fixed face order into its own disjoint slices, so the
//! result is bitwise identical for any number of threads (no atomics, no unordered reductions).
//!
//! ```
//! use capsflow::membrane::{Capsules, MembraneParams, Mesh};
//! let params = MembraneParams { mu_m: 0.5, e_m: Some(0.05), k_v: 0.1,
//!                               ..MembraneParams::skalak(0.01, 0.01) };
//! let mut caps = Capsules::new(params).unwrap();
//! let sphere = caps.add_template(Mesh::icosphere(11, 8.0, [0.0; 3]).unwrap()).unwrap();
//! let c = caps.add_capsule(sphere, [20.0, 20.0, 20.0]).unwrap();
//! // each time step: move caps.positions_mut(), then
//! caps.compute_forces(1.0);
//! let (fe, fv) = (caps.elastic_forces(), caps.viscous_forces());
//! assert_eq!(fe.len(), caps.num_nodes());
//! assert_eq!(caps.node_range(c), 0..1212);
//! let shape = caps.shapes()[c];
//! assert!(shape.deformation < 1e-12);
//! ```

use super::hinge_viscosity::HingeState;
use super::law::{cauchy_green, deformation_gradient};
use super::maxwell_viscosity::{
    export_states, from_lanes, import_states, to_lanes, MaxwellLanes, MaxwellState,
};
use super::mesh::{corners, Mesh, MeshError};
use super::reference::Reference;
use crate::membrane::shape::{analyse, Shape};
use rayon::prelude::*;
use std::sync::Arc;

pub use super::force_pass::{
    capsule_energy, capsule_face_fields, capsule_forces, CapsuleStats, FaceField,
};
pub use super::params::{LawKind, MembraneError, MembraneParams, Model};

/// A mesh's topology and reference geometry, shared by the capsules built from it.
#[derive(Clone, Debug)]
pub struct Template {
    /// The mesh as given (its vertices are the reference shape).
    pub mesh: Mesh,
    /// Reference geometry of `mesh`.
    pub reference: Reference,
    /// Dashpot weights of the hinges per unit c ([`super::hinge_viscosity::unit_weights`]).
    pub hinge_unit_weights: Vec<f64>,
}

impl Template {
    /// Validates `mesh` ([`Mesh::validate`]) and builds its reference geometry.
    pub fn new(mesh: Mesh) -> Result<Self, MeshError> {
        mesh.validate()?;
        let reference = Reference::new(&mesh.vertices, &mesh.faces);
        let hinge_unit_weights =
            super::hinge_viscosity::unit_weights(&mesh.vertices, &reference.hinges);
        Ok(Template {
            mesh,
            reference,
            hinge_unit_weights,
        })
    }
}
/// Keeps the entries i of `v` with `keep[i]`, in order.
pub fn retain_by<T>(v: &mut Vec<T>, keep: &[bool]) {
    assert_eq!(v.len(), keep.len());
    let mut k = keep.iter();
    v.retain(|_| *k.next().unwrap());
}

/// Splits `s` into consecutive pieces at `offsets` (offsets[0] = 0, last = s.len()).
fn split_by<'a, T>(mut s: &'a mut [T], offsets: &[usize]) -> Vec<&'a mut [T]> {
    let mut out = Vec::with_capacity(offsets.len().saturating_sub(1));
    for w in offsets.windows(2) {
        let (head, tail) = s.split_at_mut(w[1] - w[0]);
        out.push(head);
        s = tail;
    }
    out
}

/// One node's two-step mean ([`Capsules::two_step_mean`]): `now` ← ½ (uⁿ + uⁿ⁻¹), `last` ←
/// uⁿ (a node with no uⁿ⁻¹, marked +∞, keeps its uⁿ).
#[inline]
fn mean_of_two_steps((now, last): (&mut [f64; 3], &mut [f64; 3])) {
    let n = *now;
    let p = if last[0].is_finite() { *last } else { n };
    *now = std::array::from_fn(|a| 0.5 * n[a] + 0.5 * p[a]);
    *last = n;
}

/// Restores a per-node vector from a checkpoint's `src`: copied when it has one entry per node,
/// every entry set to `none` when it is empty (a checkpoint from before the vector existed).
fn restore_per_node(
    dst: &mut [[f64; 3]],
    src: &[[f64; 3]],
    none: [f64; 3],
) -> Result<(), MembraneError> {
    if src.is_empty() {
        dst.fill(none);
    } else if src.len() != dst.len() {
        return Err(MembraneError::NodeCount {
            got: src.len(),
            expected: dst.len(),
        });
    } else {
        dst.copy_from_slice(src);
    }
    Ok(())
}

/// Everything one capsule carries: its template, nodes, the forces and scalars of the last
/// force pass and its Maxwell states. Capsules move between containers as parts (between the
/// ranks of a distributed run, `crate::sim::coupled::distributed`), unchanged bit for bit.
#[derive(Clone, Debug, PartialEq)]
pub struct CapsulePart {
    pub template: usize,
    pub positions: Vec<[f64; 3]>,
    pub elastic: Vec<[f64; 3]>,
    pub viscous: Vec<[f64; 3]>,
    pub slip: Vec<[f64; 3]>,
    /// [`Capsules::last_interpolated`] of its nodes.
    pub last_interpolated: Vec<[f64; 3]>,
    pub states: Vec<MaxwellState>,
    /// Hinge states of the bending viscosity, one per hinge of the template.
    pub hinges: Vec<HingeState>,
    pub stats: CapsuleStats,
}

/// All capsules of a run (module docs).
#[derive(Clone, Debug)]
pub struct Capsules {
    params: MembraneParams,
    model: Model,
    templates: Vec<Arc<Template>>,
    template_of: Vec<usize>,
    node_offsets: Vec<usize>,
    face_offsets: Vec<usize>,
    positions: Vec<[f64; 3]>,
    elastic: Vec<[f64; 3]>,
    viscous: Vec<[f64; 3]>,
    /// The slip Δx − u Δt of the last semi-implicit move ([`super::self_mobility`]), the
    /// next solve's starting guess.
    slip: Vec<[f64; 3]>,
    /// The interpolated velocity each node had at the last semi-implicit move, before the
    /// two-step mean ([`Capsules::last_interpolated`]); +∞ before the first (a marker that,
    /// unlike NaN, compares equal to itself, so that parts compare).
    last_interpolated: Vec<[f64; 3]>,
    /// Maxwell states in blocks of `LANES` faces, capsule c owning blocks
    /// `block_offsets[c]..block_offsets[c + 1]`.
    states: Vec<MaxwellLanes>,
    block_offsets: Vec<usize>,
    /// Hinge states of the bending viscosity ([`super::hinge_viscosity`]), capsule c owning
    /// `hinge_offsets[c]..hinge_offsets[c + 1]`.
    hinge_states: Vec<HingeState>,
    hinge_offsets: Vec<usize>,
    stats: Vec<CapsuleStats>,
    /// Whether the last semi-implicit solve of each capsule went past the early stop: a guess
    /// for the next one that changes only its cost (`keep_frozen` of
    /// [`super::self_mobility::solve_move`]), so not part of a checkpoint.
    full_path_last: Vec<bool>,
}

impl Capsules {
    /// An empty container with validated parameters.
    pub fn new(params: MembraneParams) -> Result<Self, MembraneError> {
        params.validate()?;
        Ok(Capsules {
            params,
            model: Model::new(&params),
            templates: Vec::new(),
            template_of: Vec::new(),
            node_offsets: vec![0],
            face_offsets: vec![0],
            positions: Vec::new(),
            elastic: Vec::new(),
            viscous: Vec::new(),
            slip: Vec::new(),
            last_interpolated: Vec::new(),
            states: Vec::new(),
            block_offsets: vec![0],
            hinge_states: Vec::new(),
            hinge_offsets: vec![0],
            stats: Vec::new(),
            full_path_last: Vec::new(),
        })
    }

    /// The parameters.
    pub fn params(&self) -> &MembraneParams {
        &self.params
    }
    /// The model built from them.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// Registers a mesh (validated) as a template; returns its index.
    pub fn add_template(&mut self, mesh: Mesh) -> Result<usize, MembraneError> {
        self.templates.push(Arc::new(Template::new(mesh)?));
        Ok(self.templates.len() - 1)
    }

    /// The template `t`.
    pub fn template(&self, t: usize) -> &Arc<Template> {
        &self.templates[t]
    }

    /// Adds a capsule of template `t` in its reference shape translated by `shift`; returns its
    /// index.
    pub fn add_capsule(&mut self, t: usize, shift: [f64; 3]) -> Result<usize, MembraneError> {
        let tpl = self.templates.get(t).ok_or(MembraneError::NoTemplate(t))?;
        let x: Vec<[f64; 3]> = tpl
            .mesh
            .vertices
            .iter()
            .map(|v| [v[0] + shift[0], v[1] + shift[1], v[2] + shift[2]])
            .collect();
        self.add_capsule_with_positions(t, x)
    }

    /// Adds a capsule of template `t` with given node positions (e.g. rotated or pre-deformed;
    /// the stress-free shape stays the template's). The Maxwell history starts unstressed at
    /// these positions.
    pub fn add_capsule_with_positions(
        &mut self,
        t: usize,
        x: Vec<[f64; 3]>,
    ) -> Result<usize, MembraneError> {
        let tpl = self
            .templates
            .get(t)
            .ok_or(MembraneError::NoTemplate(t))?
            .clone();
        if x.len() != tpl.mesh.vertices.len() {
            return Err(MembraneError::NodeCount {
                got: x.len(),
                expected: tpl.mesh.vertices.len(),
            });
        }
        let fresh: Vec<MaxwellState> = tpl
            .mesh
            .faces
            .iter()
            .zip(&tpl.reference.faces)
            .map(|(f, r)| {
                MaxwellState::at_rest(cauchy_green(&deformation_gradient(&corners(&x, f), r)))
            })
            .collect();
        self.states.extend(to_lanes(&fresh));
        self.block_offsets.push(self.states.len());
        self.hinge_states
            .extend(super::hinge_viscosity::at_rest(&tpl.reference.hinges, &x));
        self.hinge_offsets.push(self.hinge_states.len());
        self.positions.extend_from_slice(&x);
        self.elastic.resize(self.positions.len(), [0.0; 3]);
        self.viscous.resize(self.positions.len(), [0.0; 3]);
        self.slip.resize(self.positions.len(), [0.0; 3]);
        self.last_interpolated
            .resize(self.positions.len(), [f64::INFINITY; 3]);
        self.node_offsets.push(self.positions.len());
        self.face_offsets
            .push(self.face_offsets.last().unwrap() + fresh.len());
        self.template_of.push(t);
        self.stats.push(CapsuleStats::default());
        Ok(self.template_of.len() - 1)
    }

    /// Number of capsules.
    pub fn len(&self) -> usize {
        self.template_of.len()
    }
    /// Whether there are no capsules.
    pub fn is_empty(&self) -> bool {
        self.template_of.is_empty()
    }
    /// Total number of nodes.
    pub fn num_nodes(&self) -> usize {
        self.positions.len()
    }
    /// Total number of faces.
    pub fn num_faces(&self) -> usize {
        *self.face_offsets.last().unwrap()
    }
    /// Nodes of capsule `c` in the flat arrays.
    pub fn node_range(&self, c: usize) -> std::ops::Range<usize> {
        self.node_offsets[c]..self.node_offsets[c + 1]
    }
    /// Faces of capsule `c` in the flat per-face arrays.
    pub fn face_range(&self, c: usize) -> std::ops::Range<usize> {
        self.face_offsets[c]..self.face_offsets[c + 1]
    }
    /// Template index of capsule `c`.
    pub fn template_of(&self, c: usize) -> usize {
        self.template_of[c]
    }
    /// Faces of capsule `c`, as indices local to its node range.
    pub fn faces_of(&self, c: usize) -> &[[u32; 3]] {
        &self.templates[self.template_of[c]].mesh.faces
    }

    /// All node positions.
    pub fn positions(&self) -> &[[f64; 3]] {
        &self.positions
    }
    /// All node positions, mutable (the IB step moves them).
    pub fn positions_mut(&mut self) -> &mut [[f64; 3]] {
        &mut self.positions
    }
    /// Elastic forces (law + volume + area) from the last [`Capsules::compute_forces`].
    pub fn elastic_forces(&self) -> &[[f64; 3]] {
        &self.elastic
    }
    /// Viscous (Maxwell) forces from the last [`Capsules::compute_forces`].
    pub fn viscous_forces(&self) -> &[[f64; 3]] {
        &self.viscous
    }
    /// The slip Δx − u Δt of the last semi-implicit move, per node (zero before the first
    /// and without membrane viscosity): the warm start of the next
    /// [`Capsules::self_mobility_moves`], so part of the state a checkpoint keeps.
    pub fn slip(&self) -> &[[f64; 3]] {
        &self.slip
    }
    /// Restores the slip ([`Capsules::slip`]); an empty `slip` sets it to zero (a checkpoint
    /// without one: the next solve starts from the explicit move).
    pub fn set_slip(&mut self, slip: &[[f64; 3]]) -> Result<(), MembraneError> {
        restore_per_node(&mut self.slip, slip, [0.0; 3])
    }
    /// The interpolated velocity of every node at the last semi-implicit move, before the
    /// two-step mean of [`Capsules::two_step_mean`] (+∞ where there was none yet): part of
    /// the state a checkpoint keeps.
    pub fn last_interpolated(&self) -> &[[f64; 3]] {
        &self.last_interpolated
    }
    /// Restores [`Capsules::last_interpolated`]; an empty `u` marks every node as having none
    /// (a checkpoint from before the two-step mean: its next move uses the step's velocity).
    pub fn set_last_interpolated(&mut self, u: &[[f64; 3]]) -> Result<(), MembraneError> {
        restore_per_node(&mut self.last_interpolated, u, [f64::INFINITY; 3])
    }
    /// Replaces every node's interpolated velocity `u` by the mean of it and the one of the
    /// step before, ½ (uⁿ + uⁿ⁻¹), and keeps uⁿ for the next step (a node with none before
    /// keeps its uⁿ).
    ///
    /// Why: the semi-implicit move holds the stiff membrane modes back from the fluid, so
    /// that in the stiff limit a node exerts a drag −u/m on the fluid, one step after it
    /// read u. The lattice has a mode that flips sign every step: the longitudinal velocity
    /// at the edge of the Brillouin zone, e.g. u_x ∝ (−1)^x, for which streaming gives
    /// j_x → −j_x exactly at any τ. A drag lagged by one step pushes that mode along instead
    /// of against it, and it grows by about h/m per step (h the fluid's one-step response
    /// to a node force) — the face mode of dense suspensions (docs/validation.md). The mean
    /// of two steps has no component of a mode that flips every step, so the drag no longer
    /// feeds it (the flip's amplification factor −1 − h/m becomes −1); for the smooth flow
    /// it is the velocity at the half step, a lag of ½ Δt.
    pub fn two_step_mean(&mut self, u: &mut [[f64; 3]]) {
        u.par_iter_mut()
            .zip(self.last_interpolated.par_iter_mut())
            .with_min_len(4096)
            .for_each(mean_of_two_steps);
    }
    /// Per-capsule scalars from the last [`Capsules::compute_forces`].
    pub fn stats(&self) -> &[CapsuleStats] {
        &self.stats
    }
    /// The per-face Maxwell states of capsule `c` (copied out of the block layout).
    pub fn maxwell_states(&self, c: usize) -> Vec<MaxwellState> {
        let b = &self.states[self.block_offsets[c]..self.block_offsets[c + 1]];
        from_lanes(b, self.face_range(c).len())
    }

    /// All per-face Maxwell states, capsule after capsule.
    pub fn all_maxwell_states(&self) -> Vec<MaxwellState> {
        (0..self.len())
            .flat_map(|c| self.maxwell_states(c))
            .collect()
    }

    /// Computes all membrane forces from the current positions, advancing the Maxwell states by
    /// one step `dt` (call exactly once per time step). Parallel over capsules; the result does
    /// not depend on the number of threads.
    pub fn compute_forces(&mut self, dt: f64) {
        let hinge = self.hinge_active();
        let model = &self.model;
        let templates = &self.templates;
        let xs: Vec<&[[f64; 3]]> = self
            .node_offsets
            .windows(2)
            .map(|w| &self.positions[w[0]..w[1]])
            .collect();
        let es = split_by(&mut self.elastic, &self.node_offsets);
        let vs = split_by(&mut self.viscous, &self.node_offsets);
        let ss = split_by(&mut self.states, &self.block_offsets);
        let hs = split_by(&mut self.hinge_states, &self.hinge_offsets);
        let tpl_of = &self.template_of;
        let (gain, decay) = (model.viscosity.gain(dt), model.viscosity.decay(dt));
        self.stats
            .par_iter_mut()
            .zip(xs)
            .zip(es)
            .zip(vs)
            .zip(ss)
            .zip(hs)
            .enumerate()
            .for_each(|(c, (((((stat, x), e), v), s), h))| {
                let tpl = &templates[tpl_of[c]];
                *stat = capsule_forces(model, &tpl.reference, &tpl.mesh.faces, x, s, dt, e, v);
                if hinge {
                    super::hinge_viscosity::step_forces(
                        gain,
                        decay,
                        &tpl.reference.hinges,
                        &tpl.hinge_unit_weights,
                        model.hinge_c,
                        x,
                        h,
                        v,
                    );
                }
            });
    }

    /// The semi-implicit node displacements of one step ([`super::self_mobility`]): from the
    /// interpolated velocities `u` (first replaced by their two-step mean,
    /// [`Capsules::two_step_mean`], where `two_step_mean` says so), the self-mobility
    /// `mobility(x)` of every node at x and this step's viscous forces, solves
    /// (M⁻¹ + G K) Δx = M⁻¹ u − (1 − a) φ_v per capsule into `dx`, and removes the volume
    /// change of the slip Δx − u ([`super::self_mobility::project_volume_slip`]). Parallel
    /// over capsules, each solved alone, so the result does not depend on the number of
    /// threads; the mean and the mobilities are taken capsule by capsule too, while the
    /// capsule's nodes are in cache for its solve. Returns the counts of the capsules' solves.
    /// Without membrane viscosity `dx` = `u` (and `u` is left as it is).
    #[allow(clippy::too_many_arguments)]
    pub fn self_mobility_moves(
        &mut self,
        dt: f64,
        mobility: impl Fn([f64; 3]) -> f64 + Sync,
        two_step_mean: bool,
        u: &mut [[f64; 3]],
        dx: &mut [[f64; 3]],
        max_iterations: usize,
        tolerance: f64,
    ) -> super::self_mobility::MoveStats {
        use super::self_mobility::MoveStats;
        let visc = self.model.viscosity;
        if !visc.is_active() {
            dx.copy_from_slice(u);
            return MoveStats::default();
        }
        let (gain, relax) = (visc.gain(dt), 1.0 - visc.decay(dt));
        let hinge_c = self.model.hinge_c;
        let hinge = hinge_c > 0.0;
        let offs = &self.node_offsets;
        let ds = split_by(dx, offs);
        let us = split_by(u, offs);
        let slips = split_by(&mut self.slip, offs);
        let lasts = split_by(&mut self.last_interpolated, offs);
        self.full_path_last
            .resize(self.node_offsets.len() - 1, false);
        let (templates, template_of) = (&self.templates, &self.template_of);
        let (positions, viscous) = (&self.positions, &self.viscous);
        ds.into_par_iter()
            .zip(us)
            .zip(slips)
            .zip(lasts)
            .zip(self.full_path_last.par_iter_mut())
            .enumerate()
            .map_init(
                super::self_mobility::Scratch::default,
                |s, (c, ((((d, u), slip), last), full))| {
                    let r = offs[c]..offs[c + 1];
                    let tpl = &templates[template_of[c]];
                    let x = &positions[r.clone()];
                    if two_step_mean {
                        u.iter_mut()
                            .zip(last.iter_mut())
                            .for_each(mean_of_two_steps);
                    }
                    let u = &*u;
                    let mut m = std::mem::take(&mut s.mobility);
                    m.clear();
                    m.extend(x.iter().map(|p| mobility(*p)));
                    for ((di, ui), si) in d.iter_mut().zip(u).zip(slip.iter()) {
                        *di = std::array::from_fn(|a| ui[a] + si[a]);
                    }
                    let st = super::self_mobility::solve_move(
                        &tpl.reference,
                        &tpl.mesh.faces,
                        hinge.then_some((&tpl.hinge_unit_weights[..], hinge_c)),
                        x,
                        gain,
                        relax,
                        &m,
                        u,
                        &viscous[r],
                        d,
                        max_iterations,
                        tolerance,
                        *full,
                        s,
                    );
                    s.mobility = m;
                    *full = !st.early_stop;
                    super::self_mobility::project_volume_slip(&s.grad, u, d);
                    for ((si, di), ui) in slip.iter_mut().zip(d.iter()).zip(u) {
                        *si = std::array::from_fn(|a| di[a] - ui[a]);
                    }
                    MoveStats::of(&st)
                },
            )
            .reduce(MoveStats::default, MoveStats::merge)
    }

    /// Corrects the node displacements `dx` of every capsule so that each keeps its
    /// reference volume V0 ([`super::self_mobility::constrain_volume`]), in parallel over
    /// capsules (each alone: independent of the number of threads). Returns the largest
    /// relative volume error removed.
    pub fn constrain_volumes(&self, dx: &mut [[f64; 3]]) -> f64 {
        let offs = &self.node_offsets;
        split_by(dx, offs)
            .into_par_iter()
            .enumerate()
            .map_init(
                || (Vec::new(), Vec::new()),
                |(grad, moved), (c, d)| {
                    let tpl = &self.templates[self.template_of[c]];
                    super::self_mobility::constrain_volume(
                        &tpl.mesh.faces,
                        &self.positions[offs[c]..offs[c + 1]],
                        tpl.reference.volume0,
                        d,
                        grad,
                        moved,
                    )
                    .abs()
                },
            )
            .reduce(|| 0.0, f64::max)
    }

    /// How much the viscous tension alternates between neighbouring faces, summed over every
    /// capsule ([`super::face_mode`]). For the diagnosis of a failed run: the face adjacency
    /// is built here, once per template, not kept.
    pub fn face_mode(&self) -> super::face_mode::FaceMode {
        let neighbours: Vec<Vec<[u32; 3]>> = self
            .templates
            .iter()
            .map(|t| super::face_mode::edge_neighbours(&t.mesh.faces))
            .collect();
        let mut fm = super::face_mode::FaceMode::default();
        let mut t = Vec::new();
        for c in 0..self.len() {
            t.clear();
            t.extend(self.face_fields(c).iter().map(|f| f.viscous_tension));
            fm.add(&t, &neighbours[self.template_of[c]]);
        }
        fm
    }

    /// Potential energy of capsule `c` at the current positions (no state change).
    pub fn energy(&self, c: usize) -> f64 {
        let tpl = &self.templates[self.template_of[c]];
        capsule_energy(
            &self.model,
            &tpl.reference,
            &tpl.mesh.faces,
            &self.positions[self.node_range(c)],
        )
    }

    /// Per-face output fields of capsule `c` at the current positions and Maxwell state.
    pub fn face_fields(&self, c: usize) -> Vec<FaceField> {
        let tpl = &self.templates[self.template_of[c]];
        capsule_face_fields(
            &self.model,
            &tpl.reference,
            &tpl.mesh.faces,
            &self.positions[self.node_range(c)],
            &self.maxwell_states(c),
        )
    }

    /// Shape analysis ([`crate::membrane::shape::analyse`]) of every capsule, in parallel.
    pub fn shapes(&self) -> Vec<Shape> {
        (0..self.len())
            .into_par_iter()
            .map(|c| analyse(&self.positions[self.node_range(c)], self.faces_of(c)))
            .collect()
    }

    /// Maxwell states flattened for a checkpoint (6 values per face, all capsules in order).
    pub fn export_viscous_state(&self) -> Vec<f64> {
        export_states(&self.all_maxwell_states())
    }
    /// Restores Maxwell states written by [`Capsules::export_viscous_state`].
    pub fn import_viscous_state(&mut self, data: &[f64]) -> Result<(), MembraneError> {
        let all = import_states(data, self.num_faces())?;
        let mut blocks = Vec::with_capacity(self.states.len());
        for c in 0..self.len() {
            blocks.extend(to_lanes(&all[self.face_range(c)]));
        }
        self.states = blocks;
        Ok(())
    }
    /// Hinge states flattened for a checkpoint (moment and last angle per hinge, all capsules
    /// in order).
    /// Empty where the bending viscosity is off: its states are not kept current then, and a
    /// run resumed with it on starts them at rest.
    pub fn export_hinge_state(&self) -> Vec<f64> {
        if self.hinge_active() {
            self.hinge_states.as_flattened().to_vec()
        } else {
            Vec::new()
        }
    }
    /// Whether the bending viscosity acts (c > 0 and membrane viscosity on).
    fn hinge_active(&self) -> bool {
        self.model.hinge_c > 0.0 && self.model.viscosity.is_active()
    }
    /// Restores hinge states written by [`Capsules::export_hinge_state`]; empty data (a
    /// checkpoint from before the bending viscosity) starts them at rest at the current
    /// positions.
    pub fn import_hinge_state(&mut self, data: &[f64]) -> Result<(), MembraneError> {
        if data.is_empty() {
            self.reset_hinge_history();
            return Ok(());
        }
        if data.len() != 2 * self.hinge_states.len() || data.iter().any(|v| !v.is_finite()) {
            return Err(MembraneError::HingeState {
                got: data.len(),
                expected: 2 * self.hinge_states.len(),
            });
        }
        for (s, d) in self.hinge_states.iter_mut().zip(data.chunks_exact(2)) {
            *s = [d[0], d[1]];
        }
        Ok(())
    }
    /// No hinge moments, and the last angles the current ones.
    fn reset_hinge_history(&mut self) {
        for c in 0..self.len() {
            let tpl = &self.templates[self.template_of[c]];
            let fresh = super::hinge_viscosity::at_rest(
                &tpl.reference.hinges,
                &self.positions[self.node_range(c)],
            );
            self.hinge_states[self.hinge_offsets[c]..self.hinge_offsets[c + 1]]
                .copy_from_slice(&fresh);
        }
    }
    /// Capsule `c` as a part.
    pub fn part(&self, c: usize) -> CapsulePart {
        let r = self.node_range(c);
        CapsulePart {
            template: self.template_of[c],
            positions: self.positions[r.clone()].to_vec(),
            elastic: self.elastic[r.clone()].to_vec(),
            viscous: self.viscous[r.clone()].to_vec(),
            slip: self.slip[r.clone()].to_vec(),
            last_interpolated: self.last_interpolated[r].to_vec(),
            states: self.maxwell_states(c),
            hinges: self.hinge_states[self.hinge_offsets[c]..self.hinge_offsets[c + 1]].to_vec(),
            stats: self.stats[c],
        }
    }

    /// A container with the parameters and templates of this one that holds `parts`, in
    /// order. Each capsule computes its forces exactly as it did here.
    pub fn with_parts(&self, parts: Vec<CapsulePart>) -> Result<Capsules, MembraneError> {
        let mut out = Capsules {
            templates: self.templates.clone(),
            ..Capsules::new(self.params)?
        };
        for p in parts {
            out.push_part(p)?;
        }
        Ok(out)
    }

    /// Appends a capsule given as a part (of a container with the same templates).
    pub fn push_part(&mut self, p: CapsulePart) -> Result<(), MembraneError> {
        let tpl = self
            .templates
            .get(p.template)
            .ok_or(MembraneError::NoTemplate(p.template))?;
        let (nodes, faces) = (tpl.mesh.vertices.len(), tpl.mesh.faces.len());
        if [
            p.positions.len(),
            p.elastic.len(),
            p.viscous.len(),
            p.slip.len(),
            p.last_interpolated.len(),
        ] != [nodes; 5]
        {
            return Err(MembraneError::NodeCount {
                got: p.positions.len(),
                expected: nodes,
            });
        }
        if p.states.len() != faces {
            return Err(MembraneError::NodeCount {
                got: p.states.len(),
                expected: faces,
            });
        }
        if p.hinges.len() != tpl.reference.hinges.len() {
            return Err(MembraneError::NodeCount {
                got: p.hinges.len(),
                expected: tpl.reference.hinges.len(),
            });
        }
        self.states.extend(to_lanes(&p.states));
        self.block_offsets.push(self.states.len());
        self.hinge_states.extend_from_slice(&p.hinges);
        self.hinge_offsets.push(self.hinge_states.len());
        self.positions.extend_from_slice(&p.positions);
        self.elastic.extend_from_slice(&p.elastic);
        self.viscous.extend_from_slice(&p.viscous);
        self.slip.extend_from_slice(&p.slip);
        self.last_interpolated
            .extend_from_slice(&p.last_interpolated);
        self.node_offsets.push(self.positions.len());
        self.face_offsets
            .push(self.face_offsets.last().unwrap() + faces);
        self.template_of.push(p.template);
        self.stats.push(p.stats);
        Ok(())
    }

    /// Keeps the capsules c with `keep[c]`, in order (the others' data is dropped in place,
    /// without copying the kept ones out).
    pub fn retain(&mut self, keep: &[bool]) {
        assert_eq!(keep.len(), self.len());
        let node_keep: Vec<bool> = (0..self.len())
            .flat_map(|c| std::iter::repeat_n(keep[c], self.node_range(c).len()))
            .collect();
        let hinge_keep: Vec<bool> = (0..self.len())
            .flat_map(|c| {
                std::iter::repeat_n(keep[c], self.hinge_offsets[c + 1] - self.hinge_offsets[c])
            })
            .collect();
        let block_keep: Vec<bool> = (0..self.len())
            .flat_map(|c| {
                std::iter::repeat_n(keep[c], self.block_offsets[c + 1] - self.block_offsets[c])
            })
            .collect();
        retain_by(&mut self.positions, &node_keep);
        retain_by(&mut self.elastic, &node_keep);
        retain_by(&mut self.viscous, &node_keep);
        retain_by(&mut self.slip, &node_keep);
        retain_by(&mut self.last_interpolated, &node_keep);
        retain_by(&mut self.states, &block_keep);
        retain_by(&mut self.hinge_states, &hinge_keep);
        let counts: Vec<[usize; 4]> = (0..self.len())
            .filter(|&c| keep[c])
            .map(|c| {
                [
                    self.node_range(c).len(),
                    self.face_range(c).len(),
                    self.block_offsets[c + 1] - self.block_offsets[c],
                    self.hinge_offsets[c + 1] - self.hinge_offsets[c],
                ]
            })
            .collect();
        retain_by(&mut self.template_of, keep);
        retain_by(&mut self.stats, keep);
        self.node_offsets.truncate(1);
        self.face_offsets.truncate(1);
        self.block_offsets.truncate(1);
        self.hinge_offsets.truncate(1);
        for [n, f, b, h] in counts {
            self.hinge_offsets
                .push(self.hinge_offsets.last().unwrap() + h);
            self.node_offsets
                .push(self.node_offsets.last().unwrap() + n);
            self.face_offsets
                .push(self.face_offsets.last().unwrap() + f);
            self.block_offsets
                .push(self.block_offsets.last().unwrap() + b);
        }
    }

    /// Forgets the viscous history: S_M = 0 and C_prev = the current C for every face, no
    /// hinge moments, no slip and no interpolated velocity of a move before.
    pub fn reset_viscous_history(&mut self) {
        self.slip.iter_mut().for_each(|s| *s = [0.0; 3]);
        self.last_interpolated
            .iter_mut()
            .for_each(|s| *s = [f64::INFINITY; 3]);
        self.reset_hinge_history();
        let mut blocks = Vec::with_capacity(self.states.len());
        for c in 0..self.len() {
            let tpl = &self.templates[self.template_of[c]];
            let x = &self.positions[self.node_range(c)];
            let fresh: Vec<MaxwellState> = tpl
                .mesh
                .faces
                .iter()
                .zip(&tpl.reference.faces)
                .map(|(f, r)| {
                    MaxwellState::at_rest(cauchy_green(&deformation_gradient(&corners(x, f), r)))
                })
                .collect();
            blocks.extend(to_lanes(&fresh));
        }
        self.states = blocks;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_capsules() -> Capsules {
        let mut caps = Capsules::new(MembraneParams::skalak(0.01, 0.01)).unwrap();
        let t = caps
            .add_template(Mesh::icosphere(2, 3.0, [0.0; 3]).unwrap())
            .unwrap();
        caps.add_capsule(t, [10.0; 3]).unwrap();
        caps.add_capsule(t, [20.0; 3]).unwrap();
        caps
    }

    /// The move takes the two-step mean capsule by capsule, inside its parallel loop: bitwise
    /// what the separate pass over all nodes gave ([`Capsules::two_step_mean`], then the move
    /// with the mean switched off), over three steps with the viscous forces of each, for 1
    /// and 3 threads.
    #[test]
    fn the_move_takes_the_mean_as_the_separate_pass_did() {
        let mut p = MembraneParams::skalak(0.01, 0.01);
        p.mu_m = 0.5;
        let build = || {
            let mut caps = Capsules::new(p).unwrap();
            let t = caps
                .add_template(Mesh::icosphere(3, 3.0, [0.0; 3]).unwrap())
                .unwrap();
            caps.add_capsule(t, [10.0, 10.3, 9.6]).unwrap();
            caps.add_capsule(t, [20.2, 19.9, 20.4]).unwrap();
            caps
        };
        let mobility = |x: [f64; 3]| 0.3 + 0.1 * (x[0] + 2.0 * x[1] - x[2]).sin();
        let run = |fused: bool, threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let mut caps = build();
                let n = caps.num_nodes();
                let mut out = Vec::new();
                for k in 0..3 {
                    caps.compute_forces(1.0);
                    let mut u: Vec<[f64; 3]> = caps
                        .positions()
                        .iter()
                        .map(|x| {
                            let s = if k % 2 == 0 { 1.0 } else { 0.7 };
                            [1e-3 * s * x[1], -2e-4 * x[2], 1e-4 * s]
                        })
                        .collect();
                    let mut dx = vec![[0.0; 3]; n];
                    let st = if fused {
                        caps.self_mobility_moves(1.0, mobility, true, &mut u, &mut dx, 50, 1e-8)
                    } else {
                        caps.two_step_mean(&mut u);
                        caps.self_mobility_moves(1.0, mobility, false, &mut u, &mut dx, 50, 1e-8)
                    };
                    assert!(st.iterations > 0);
                    caps.positions_mut()
                        .iter_mut()
                        .zip(&dx)
                        .for_each(|(x, d)| (0..3).for_each(|a| x[a] += d[a]));
                    out.push((u, dx));
                }
                out
            })
        };
        let reference = run(false, 1);
        for threads in [1, 3] {
            assert_eq!(run(true, threads), reference, "{threads} threads");
        }
    }

    /// The two-step mean: the first move keeps the step's velocity; after it, a velocity that
    /// flips every step averages to zero, a constant one stays, a linear ramp lags by half a
    /// step; the state survives a round trip through parts and a checkpoint's restore.
    #[test]
    fn the_two_step_mean_removes_a_mode_that_flips_every_step() {
        let mut caps = two_capsules();
        let n = caps.num_nodes();
        let flip = |k: usize, i: usize| -> [f64; 3] {
            let s = if k.is_multiple_of(2) { 1.0 } else { -1.0 };
            [s * (1.0 + i as f64), -s * 0.5, 0.25 * s]
        };
        let mut u: Vec<[f64; 3]> = (0..n).map(|i| flip(0, i)).collect();
        caps.two_step_mean(&mut u);
        assert!(
            (0..n).all(|i| u[i] == flip(0, i)),
            "the first move changed u"
        );
        for k in 1..5 {
            let mut u: Vec<[f64; 3]> = (0..n).map(|i| flip(k, i)).collect();
            caps.two_step_mean(&mut u);
            assert!(
                u.iter().flatten().all(|&v| v == 0.0),
                "step {k}: {:?}",
                u[0]
            );
        }
        // a ramp u = a + b k lags by half a step: a + b (k − ½)
        let mut caps = two_capsules();
        for k in 0..4 {
            let mut u = vec![[1.0 + 2.0 * k as f64, 0.0, 0.0]; n];
            caps.two_step_mean(&mut u);
            let expect = if k == 0 {
                1.0
            } else {
                1.0 + 2.0 * (k as f64 - 0.5)
            };
            assert!(u.iter().all(|v| v[0] == expect), "step {k}: {}", u[0][0]);
        }
        // parts carry it; an empty restore forgets it; a restore sets it back
        let kept = caps.last_interpolated().to_vec();
        let again = caps.with_parts(vec![caps.part(0), caps.part(1)]).unwrap();
        assert_eq!(again.last_interpolated(), &kept[..]);
        caps.set_last_interpolated(&[]).unwrap();
        assert!(caps
            .last_interpolated()
            .iter()
            .flatten()
            .all(|v| v.is_infinite()));
        caps.set_last_interpolated(&kept).unwrap();
        assert_eq!(caps.last_interpolated(), &kept[..]);
        assert!(caps.set_last_interpolated(&kept[1..]).is_err());
    }
}
