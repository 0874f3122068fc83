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
//! The force loop takes `LANES` = 8 faces at a time: it gathers their corners into
//! [`Lanes`] values, runs the per-face mathematics (the same generic functions as for one
//! face: [`deformation_gradient`], the law, [`maxwell_update`], [`pk1_to_nodal_forces`]) on all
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

use super::bending::{add_bending_forces, bending_energy, dihedral_modulus};
use super::law::{
    cauchy_green, deformation_gradient, pk1, pk1_to_nodal_forces, ElasticLaw, Law, LawResponse,
};
use super::maxwell_viscosity::{
    export_states, from_lanes, import_states, maxwell_update, to_lanes, MaxwellLanes, MaxwellState,
    StateError, Viscosity,
};
use super::mesh::{corners, Mesh, MeshError};
use super::neo_hookean::NeoHookean;
use super::reference::{FaceRef, Reference};
use super::skalak::Skalak;
use super::tensor::{cross, sub3, Lanes, Mat32, Real, Sym2, LANES};
use super::volume::{add_area_forces, volume_about};
use crate::membrane::shape::{analyse, Shape};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use thiserror::Error;

/// Which hyperelastic law.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum LawKind {
    /// [`Skalak`] with k_S and k_α.
    #[default]
    Skalak,
    /// [`NeoHookean`] with k_S (k_α unused).
    NeoHookean,
}

/// Membrane parameters in absolute lattice units (a units module derives them from Ca, C, Bq…).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MembraneParams {
    /// Elastic law.
    pub law: LawKind,
    /// Shear modulus k_S (Krüger convention, docs/design.md §1).
    pub k_s: f64,
    /// Area-dilatation modulus k_α (Skalak only).
    pub k_alpha: f64,
    /// Membrane viscosity μ_m (0: none).
    pub mu_m: f64,
    /// Maxwell spring E_M; `None`: Kelvin–Voigt limit (t_M = 0).
    pub e_m: Option<f64>,
    /// Volume modulus k_V (0: no volume penalty).
    pub k_v: f64,
    /// Global-area modulus k_A (0, the default: off).
    pub k_area: f64,
    /// Helfrich bending modulus κ (energy units; 0, the default and the paper's: none),
    /// through the dihedral-angle model of [`super::bending`].
    #[serde(default)]
    pub kappa: f64,
}

impl MembraneParams {
    /// Skalak membrane, no viscosity, no penalties.
    pub fn skalak(k_s: f64, k_alpha: f64) -> Self {
        MembraneParams {
            law: LawKind::Skalak,
            k_s,
            k_alpha,
            mu_m: 0.0,
            e_m: None,
            k_v: 0.0,
            k_area: 0.0,
            kappa: 0.0,
        }
    }
    /// Neo-Hookean membrane, no viscosity, no penalties.
    pub fn neo_hookean(k_s: f64) -> Self {
        MembraneParams {
            law: LawKind::NeoHookean,
            ..Self::skalak(k_s, 0.0)
        }
    }
    /// Checks every value is finite and non-negative, k_S > 0, E_M > 0 when given.
    pub fn validate(&self) -> Result<(), MembraneError> {
        let bad = |name: &'static str, v: f64| MembraneError::Parameter { name, value: v };
        if !(self.k_s.is_finite() && self.k_s > 0.0) {
            return Err(bad("k_s", self.k_s));
        }
        for (name, v) in [
            ("k_alpha", self.k_alpha),
            ("mu_m", self.mu_m),
            ("k_v", self.k_v),
            ("k_area", self.k_area),
            ("kappa", self.kappa),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(name, v));
            }
        }
        if let Some(e) = self.e_m {
            if !(e.is_finite() && e > 0.0) {
                return Err(bad("e_m", e));
            }
        }
        Ok(())
    }
}

/// Errors of the capsule container.
#[derive(Debug, Error)]
pub enum MembraneError {
    /// A parameter is out of range.
    #[error("membrane parameter {name} = {value} is invalid (must be finite, >= 0; k_s, e_m > 0)")]
    Parameter {
        /// Its name.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// Invalid mesh.
    #[error(transparent)]
    Mesh(#[from] MeshError),
    /// Unknown template index.
    #[error("no mesh template {0}")]
    NoTemplate(usize),
    /// Wrong number of node positions for a capsule.
    #[error("capsule positions have {got} nodes, the template has {expected}")]
    NodeCount {
        /// Given.
        got: usize,
        /// Expected.
        expected: usize,
    },
    /// Bad checkpoint data.
    #[error(transparent)]
    State(#[from] StateError),
}

/// The per-capsule physics: law, viscosity and penalties, built from [`MembraneParams`].
#[derive(Clone, Debug)]
pub struct Model {
    /// Hyperelastic law.
    pub law: Law,
    /// Maxwell branch.
    pub viscosity: Viscosity,
    /// Volume modulus k_V.
    pub k_v: f64,
    /// Global-area modulus k_A.
    pub k_area: f64,
    /// Dihedral modulus k_b = 2√3 κ ([`super::bending`]); 0: no bending.
    pub k_b: f64,
}

impl Model {
    /// The model of `p` (not validated; see [`MembraneParams::validate`]).
    pub fn new(p: &MembraneParams) -> Self {
        let law = match p.law {
            LawKind::Skalak => Law::Skalak(Skalak {
                k_s: p.k_s,
                k_alpha: p.k_alpha,
            }),
            LawKind::NeoHookean => Law::NeoHookean(NeoHookean { k_s: p.k_s }),
        };
        Model {
            law,
            viscosity: Viscosity {
                mu_m: p.mu_m,
                e_m: p.e_m,
            },
            k_v: p.k_v,
            k_area: p.k_area,
            k_b: dihedral_modulus(p.kappa),
        }
    }
}

/// A mesh's topology and reference geometry, shared by the capsules built from it.
#[derive(Clone, Debug)]
pub struct Template {
    /// The mesh as given (its vertices are the reference shape).
    pub mesh: Mesh,
    /// Reference geometry of `mesh`.
    pub reference: Reference,
}

impl Template {
    /// Validates `mesh` ([`Mesh::validate`]) and builds its reference geometry.
    pub fn new(mesh: Mesh) -> Result<Self, MeshError> {
        mesh.validate()?;
        let reference = Reference::new(&mesh.vertices, &mesh.faces);
        Ok(Template { mesh, reference })
    }
}

/// Per-capsule scalars from the last force pass.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CapsuleStats {
    /// Current volume V.
    pub volume: f64,
    /// Current area A = Σ J A0.
    pub area: f64,
    /// Hyperelastic energy Σ_f A0 w.
    pub elastic_energy: f64,
    /// Volume-penalty energy W_V.
    pub volume_energy: f64,
    /// Area-penalty energy W_A.
    pub area_energy: f64,
    /// Bending energy W_B (dihedral model).
    #[serde(default)]
    pub bending_energy: f64,
}

impl CapsuleStats {
    /// W_elastic + W_V + W_A (the potential whose negative gradient the elastic forces are).
    pub fn total_energy(&self) -> f64 {
        self.elastic_energy + self.volume_energy + self.area_energy + self.bending_energy
    }
}

/// Per-face fields for output (VTK): strain invariants, energy density, stresses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FaceField {
    /// I1 = tr C − 2.
    pub i1: f64,
    /// I2 = det C − 1.
    pub i2: f64,
    /// Area dilatation J = A/A0.
    pub j: f64,
    /// Elastic energy density w per reference area.
    pub w: f64,
    /// Maxwell stress S_M (reference frame).
    pub viscous_pk2: Sym2,
    /// Elastic Cauchy tension J⁻¹ F S Fᵀ, lab frame, `[xx, yy, zz, xy, xz, yz]`.
    pub elastic_tension: [f64; 6],
    /// Viscous Cauchy tension J⁻¹ F S_M Fᵀ, lab frame, `[xx, yy, zz, xy, xz, yz]`.
    pub viscous_tension: [f64; 6],
}

/// J⁻¹ F S Fᵀ as `[xx, yy, zz, xy, xz, yz]`.
fn cauchy_tension(f: &Mat32, s: Sym2, j: f64) -> [f64; 6] {
    let p = pk1(f, s);
    let m = |a: usize, b: usize| (p[a][0] * f[b][0] + p[a][1] * f[b][1]) / j;
    [m(0, 0), m(1, 1), m(2, 2), m(0, 1), m(0, 2), m(1, 2)]
}

#[inline(always)]
fn add_into(out: &mut [[f64; 3]], f: &[u32; 3], phi: &[[f64; 3]; 3]) {
    for k in 0..3 {
        let o = &mut out[f[k] as usize];
        o[0] += phi[k][0];
        o[1] += phi[k][1];
        o[2] += phi[k][2];
    }
}

/// Result of the per-face mathematics ([`face_kernel`]) for one face (`T = f64`) or `LANES`
/// faces (`T = Lanes`).
#[derive(Clone, Copy)]
struct FaceOut<T> {
    /// Energy density w.
    w: T,
    /// Current area J A0.
    area: T,
    /// Elastic nodal forces.
    phi_e: [[T; 3]; 3],
    /// Viscous nodal forces.
    phi_v: [[T; 3]; 3],
    /// New Maxwell stress.
    s_m: Sym2<T>,
    /// Current C (the next step's C_prev).
    c: Sym2<T>,
}

/// The per-face mathematics, identical for one face and for `LANES` faces: kinematics, law,
/// Maxwell step, P → nodal forces, and (when `VOL`) the volume force `vcoef · ∂V_f/∂x_i` of the
/// face's tetrahedron (o, a, b, c) added to the elastic forces, with
/// ∂V_f/∂x_a = (x_b − o) × (x_c − o)/6 (cyclic) and `vcoef` = −k_V (V − V0)/V0 (the viscous
/// fields are written only when `VISC`).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn face_kernel<T: Real, const VISC: bool, const VOL: bool>(
    out: &mut FaceOut<T>,
    response: impl Fn(Sym2<T>) -> LawResponse<T>,
    r: &FaceRef<T>,
    xc: &[[T; 3]; 3],
    o: [T; 3],
    vcoef: T,
    s_m: Sym2<T>,
    c_prev: Sym2<T>,
    gain: T,
    decay: T,
) {
    let fg = deformation_gradient(xc, r);
    let c = cauchy_green(&fg);
    let resp = response(c);
    out.w = resp.w;
    out.area = r.a0 * c.det().sqrt();
    out.phi_e = pk1_to_nodal_forces(&pk1(&fg, resp.s), r);
    out.c = c;
    if VISC {
        out.s_m = maxwell_update(gain, decay, s_m, c_prev, c);
        out.phi_v = pk1_to_nodal_forces(&pk1(&fg, out.s_m), r);
    } else {
        out.s_m = s_m;
    }
    if VOL {
        let (a, b, cc) = (sub3(xc[0], o), sub3(xc[1], o), sub3(xc[2], o));
        let k = vcoef / T::splat(6.0);
        let g = [cross(b, cc), cross(cc, a), cross(a, b)];
        for (phi, gi) in out.phi_e.iter_mut().zip(&g) {
            for (p, gd) in phi.iter_mut().zip(gi) {
                *p = *p + k * *gd;
            }
        }
    }
}

impl<T: Real> FaceOut<T> {
    fn zero() -> Self {
        let z = T::splat(0.0);
        FaceOut {
            w: z,
            area: z,
            phi_e: [[z; 3]; 3],
            phi_v: [[z; 3]; 3],
            s_m: Sym2::new(z, z, z),
            c: Sym2::new(z, z, z),
        }
    }
}

/// Per-capsule accumulators, filled in face order.
struct Accum<'a> {
    elastic: &'a mut [[f64; 3]],
    viscous: &'a mut [[f64; 3]],
    w: f64,
    area: f64,
}

impl Accum<'_> {
    /// Adds lane `l` of `out` (face `f` with reference area `a0`).
    #[inline(always)]
    fn add<T: Real + LaneIndex, const VISC: bool>(
        &mut self,
        f: &[u32; 3],
        a0: f64,
        out: &FaceOut<T>,
        l: usize,
    ) {
        let pick = |a: &[[T; 3]; 3]| -> [[f64; 3]; 3] {
            [
                [a[0][0].at(l), a[0][1].at(l), a[0][2].at(l)],
                [a[1][0].at(l), a[1][1].at(l), a[1][2].at(l)],
                [a[2][0].at(l), a[2][1].at(l), a[2][2].at(l)],
            ]
        };
        self.w += a0 * out.w.at(l);
        self.area += out.area.at(l);
        add_into(self.elastic, f, &pick(&out.phi_e));
        if VISC {
            add_into(self.viscous, f, &pick(&out.phi_v));
        }
    }
}

/// Reads lane `l` (`f64` has one lane).
trait LaneIndex {
    fn at(&self, l: usize) -> f64;
}
impl LaneIndex for f64 {
    #[inline(always)]
    fn at(&self, _: usize) -> f64 {
        *self
    }
}
impl LaneIndex for Lanes {
    #[inline(always)]
    fn at(&self, l: usize) -> f64 {
        self.0[l]
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn capsule_pass<L: ElasticLaw + ?Sized, const VISC: bool, const VOL: bool>(
    law: &L,
    model: &Model,
    reference: &Reference,
    faces: &[[u32; 3]],
    x: &[[f64; 3]],
    states: &mut [MaxwellLanes],
    dt: f64,
    elastic: &mut [[f64; 3]],
    viscous: &mut [[f64; 3]],
) -> CapsuleStats {
    elastic.iter_mut().for_each(|v| *v = [0.0; 3]);
    viscous.iter_mut().for_each(|v| *v = [0.0; 3]);
    let visc = model.viscosity;
    let (decay, gain) = (visc.decay(dt), visc.gain(dt));
    let o = x.first().copied().unwrap_or([0.0; 3]);
    // The volume first (one cheap pass), so that the volume force enters the face loop.
    let volume = volume_about(x, faces, o);
    let v0 = reference.volume0;
    let vcoef = -model.k_v * (volume - v0) / v0;
    let mut acc = Accum {
        elastic,
        viscous,
        w: 0.0,
        area: 0.0,
    };
    let n = faces.len();
    let o_l = o.map(Lanes::splat);
    let mut out = FaceOut::<Lanes>::zero();
    let pre = reference.lanes.len() == n / LANES;
    for (j, st) in states.iter_mut().enumerate() {
        let base = j * LANES;
        let m = LANES.min(n - base);
        // the padding lanes of the last block repeat the last face; they are not scattered
        let fs: [[u32; 3]; LANES] = std::array::from_fn(|l| faces[(base + l).min(n - 1)]);
        let a0: [f64; LANES] = std::array::from_fn(|l| reference.faces[(base + l).min(n - 1)].a0);
        let r = if pre && m == LANES {
            reference.lanes[j]
        } else {
            FaceRef::gather(&std::array::from_fn(|l| {
                reference.faces[(base + l).min(n - 1)]
            }))
        };
        let pts: [[[f64; 3]; 3]; LANES] = std::array::from_fn(|l| corners(x, &fs[l]));
        let xl: [[Lanes; 3]; 3] =
            std::array::from_fn(|k| std::array::from_fn(|d| Lanes::from_fn(|l| pts[l][k][d])));
        face_kernel::<Lanes, VISC, VOL>(
            &mut out,
            |c| law.response_lanes(c),
            &r,
            &xl,
            o_l,
            Lanes::splat(vcoef),
            st.s_m,
            st.c_prev,
            Lanes::splat(gain),
            Lanes::splat(decay),
        );
        st.s_m = out.s_m;
        st.c_prev = out.c;
        for l in 0..m {
            acc.add::<Lanes, VISC>(&fs[l], a0[l], &out, l);
        }
    }
    let Accum {
        elastic, w, area, ..
    } = acc;
    let volume_energy = if VOL {
        model.k_v * (volume - v0) * (volume - v0) / (2.0 * v0)
    } else {
        0.0
    };
    let area_energy = if model.k_area != 0.0 {
        add_area_forces(model.k_area, reference.area0, x, faces, elastic).1
    } else {
        0.0
    };
    let bending_energy = if model.k_b != 0.0 {
        add_bending_forces(model.k_b, &reference.hinges, x, elastic)
    } else {
        0.0
    };
    CapsuleStats {
        volume,
        area,
        elastic_energy: w,
        volume_energy,
        area_energy,
        bending_energy,
    }
}

#[allow(clippy::too_many_arguments)]
fn capsule_pass_dispatch<L: ElasticLaw + ?Sized>(
    law: &L,
    model: &Model,
    reference: &Reference,
    faces: &[[u32; 3]],
    x: &[[f64; 3]],
    states: &mut [MaxwellLanes],
    dt: f64,
    elastic: &mut [[f64; 3]],
    viscous: &mut [[f64; 3]],
) -> CapsuleStats {
    let (m, r, f) = (model, reference, faces);
    match (model.viscosity.is_active(), model.k_v != 0.0) {
        (true, true) => {
            capsule_pass::<L, true, true>(law, m, r, f, x, states, dt, elastic, viscous)
        }
        (true, false) => {
            capsule_pass::<L, true, false>(law, m, r, f, x, states, dt, elastic, viscous)
        }
        (false, true) => {
            capsule_pass::<L, false, true>(law, m, r, f, x, states, dt, elastic, viscous)
        }
        (false, false) => {
            capsule_pass::<L, false, false>(law, m, r, f, x, states, dt, elastic, viscous)
        }
    }
}

/// Membrane forces of ONE capsule (or open patch) with nodes `x`: overwrites `elastic`
/// (law + volume + area penalties) and `viscous` (Maxwell branch, advancing `states` by `dt`),
/// both of length `x.len()`. `states` holds the faces' Maxwell states in blocks of `LANES`
/// (⌈F/LANES⌉ blocks, see [`to_lanes`] and [`from_lanes`]). For an open patch set k_V = 0.
///
/// # Panics
/// If the lengths of `faces`, `reference.faces`, `states`, `x`, `elastic` and `viscous` do not
/// match, or a face index is out of range (meshes from a validated [`Template`] never are).
#[allow(clippy::too_many_arguments)]
pub fn capsule_forces(
    model: &Model,
    reference: &Reference,
    faces: &[[u32; 3]],
    x: &[[f64; 3]],
    states: &mut [MaxwellLanes],
    dt: f64,
    elastic: &mut [[f64; 3]],
    viscous: &mut [[f64; 3]],
) -> CapsuleStats {
    assert_eq!(faces.len(), reference.faces.len());
    assert_eq!(faces.len().div_ceil(LANES), states.len());
    assert_eq!(x.len(), elastic.len());
    assert_eq!(x.len(), viscous.len());
    match &model.law {
        Law::Skalak(l) => {
            capsule_pass_dispatch(l, model, reference, faces, x, states, dt, elastic, viscous)
        }
        Law::NeoHookean(l) => {
            capsule_pass_dispatch(l, model, reference, faces, x, states, dt, elastic, viscous)
        }
        Law::Custom(l) => capsule_pass_dispatch(
            l.as_ref(),
            model,
            reference,
            faces,
            x,
            states,
            dt,
            elastic,
            viscous,
        ),
    }
}

/// Potential energy Σ_f A0 w + W_V + W_A of one capsule with nodes `x` (no state change); the
/// elastic forces of [`capsule_forces`] are its negative gradient.
pub fn capsule_energy(
    model: &Model,
    reference: &Reference,
    faces: &[[u32; 3]],
    x: &[[f64; 3]],
) -> f64 {
    let mut w = 0.0;
    for (f, r) in faces.iter().zip(&reference.faces) {
        let fg = deformation_gradient(&corners(x, f), r);
        w += r.a0 * model.law.energy_density(cauchy_green(&fg));
    }
    let wv = if model.k_v != 0.0 {
        let v = volume_about(x, faces, x[0]);
        let v0 = reference.volume0;
        model.k_v * (v - v0) * (v - v0) / (2.0 * v0)
    } else {
        0.0
    };
    let wa = if model.k_area != 0.0 {
        let a = super::volume::area(x, faces);
        let a0 = reference.area0;
        model.k_area * (a - a0) * (a - a0) / (2.0 * a0)
    } else {
        0.0
    };
    let wb = if model.k_b != 0.0 {
        bending_energy(model.k_b, &reference.hinges, x)
    } else {
        0.0
    };
    w + wv + wa + wb
}

/// Per-face output fields of one capsule (see [`FaceField`]).
pub fn capsule_face_fields(
    model: &Model,
    reference: &Reference,
    faces: &[[u32; 3]],
    x: &[[f64; 3]],
    states: &[MaxwellState],
) -> Vec<FaceField> {
    faces
        .iter()
        .zip(&reference.faces)
        .zip(states)
        .map(|((f, r), st)| {
            let fg = deformation_gradient(&corners(x, f), r);
            let c = cauchy_green(&fg);
            let resp = model.law.response(c);
            let j = c.det().sqrt();
            FaceField {
                i1: c.trace() - 2.0,
                i2: c.det() - 1.0,
                j,
                w: resp.w,
                viscous_pk2: st.s_m,
                elastic_tension: cauchy_tension(&fg, resp.s, j),
                viscous_tension: cauchy_tension(&fg, st.s_m, j),
            }
        })
        .collect()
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

/// Everything one capsule carries: its template, nodes, the forces and scalars of the last
/// force pass and its Maxwell states. Capsules move between containers as parts (between the
/// ranks of a distributed run, `crate::parallel::capsules`), unchanged bit for bit.
#[derive(Clone, Debug, PartialEq)]
pub struct CapsulePart {
    pub template: usize,
    pub positions: Vec<[f64; 3]>,
    pub elastic: Vec<[f64; 3]>,
    pub viscous: Vec<[f64; 3]>,
    pub states: Vec<MaxwellState>,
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
    /// Maxwell states in blocks of `LANES` faces, capsule c owning blocks
    /// `block_offsets[c]..block_offsets[c + 1]`.
    states: Vec<MaxwellLanes>,
    block_offsets: Vec<usize>,
    stats: Vec<CapsuleStats>,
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
            states: Vec::new(),
            block_offsets: vec![0],
            stats: Vec::new(),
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
        self.positions.extend_from_slice(&x);
        self.elastic.resize(self.positions.len(), [0.0; 3]);
        self.viscous.resize(self.positions.len(), [0.0; 3]);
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
        let tpl_of = &self.template_of;
        self.stats
            .par_iter_mut()
            .zip(xs)
            .zip(es)
            .zip(vs)
            .zip(ss)
            .enumerate()
            .for_each(|(c, ((((stat, x), e), v), s))| {
                let tpl = &templates[tpl_of[c]];
                *stat = capsule_forces(model, &tpl.reference, &tpl.mesh.faces, x, s, dt, e, v);
            });
    }

    /// The semi-implicit node displacements of one step ([`super::self_mobility`]): from the
    /// interpolated velocities `u`, the self-mobility `mobility` of every node and this step's
    /// viscous forces, solves (M⁻¹ + G K) Δx = M⁻¹ u − (1 − a) φ_v per capsule into `dx`.
    /// Parallel over capsules, each solved alone, so the result does not depend on the number
    /// of threads. Returns the most iterations any capsule took. Without membrane viscosity
    /// `dx` = `u`.
    pub fn self_mobility_moves(
        &self,
        dt: f64,
        mobility: &[f64],
        u: &[[f64; 3]],
        dx: &mut [[f64; 3]],
        max_iterations: usize,
    ) -> usize {
        let visc = self.model.viscosity;
        if !visc.is_active() {
            dx.copy_from_slice(u);
            return 0;
        }
        let (gain, relax) = (visc.gain(dt), 1.0 - visc.decay(dt));
        let offs = &self.node_offsets;
        let ds = split_by(dx, offs);
        ds.into_par_iter()
            .enumerate()
            .map_init(super::self_mobility::Scratch::default, |s, (c, d)| {
                let r = offs[c]..offs[c + 1];
                let tpl = &self.templates[self.template_of[c]];
                super::self_mobility::solve_move(
                    &tpl.reference,
                    &tpl.mesh.faces,
                    &self.positions[r.clone()],
                    gain,
                    relax,
                    &mobility[r.clone()],
                    &u[r.clone()],
                    &self.viscous[r],
                    d,
                    max_iterations,
                    s,
                )
                .iterations
            })
            .max()
            .unwrap_or(0)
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
    /// Capsule `c` as a part.
    pub fn part(&self, c: usize) -> CapsulePart {
        let r = self.node_range(c);
        CapsulePart {
            template: self.template_of[c],
            positions: self.positions[r.clone()].to_vec(),
            elastic: self.elastic[r.clone()].to_vec(),
            viscous: self.viscous[r].to_vec(),
            states: self.maxwell_states(c),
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
        if [p.positions.len(), p.elastic.len(), p.viscous.len()] != [nodes; 3] {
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
        self.states.extend(to_lanes(&p.states));
        self.block_offsets.push(self.states.len());
        self.positions.extend_from_slice(&p.positions);
        self.elastic.extend_from_slice(&p.elastic);
        self.viscous.extend_from_slice(&p.viscous);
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
        let block_keep: Vec<bool> = (0..self.len())
            .flat_map(|c| {
                std::iter::repeat_n(keep[c], self.block_offsets[c + 1] - self.block_offsets[c])
            })
            .collect();
        retain_by(&mut self.positions, &node_keep);
        retain_by(&mut self.elastic, &node_keep);
        retain_by(&mut self.viscous, &node_keep);
        retain_by(&mut self.states, &block_keep);
        let counts: Vec<[usize; 3]> = (0..self.len())
            .filter(|&c| keep[c])
            .map(|c| {
                [
                    self.node_range(c).len(),
                    self.face_range(c).len(),
                    self.block_offsets[c + 1] - self.block_offsets[c],
                ]
            })
            .collect();
        retain_by(&mut self.template_of, keep);
        retain_by(&mut self.stats, keep);
        self.node_offsets.truncate(1);
        self.face_offsets.truncate(1);
        self.block_offsets.truncate(1);
        for [n, f, b] in counts {
            self.node_offsets
                .push(self.node_offsets.last().unwrap() + n);
            self.face_offsets
                .push(self.face_offsets.last().unwrap() + f);
            self.block_offsets
                .push(self.block_offsets.last().unwrap() + b);
        }
    }

    /// Forgets the viscous history: S_M = 0 and C_prev = the current C for every face.
    pub fn reset_viscous_history(&mut self) {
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
