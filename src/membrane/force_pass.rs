//! The membrane force pass of one capsule (docs/design.md §3): per face the deformation
//! gradient, the elastic law, the Maxwell branch and the volume term (`face_kernel`, generic
//! over one face or `LANES` faces), scattered into nodal forces in face order
//! ([`capsule_forces`]); the potential energy whose negative gradient the elastic forces are
//! ([`capsule_energy`]) and the per-face output fields ([`capsule_face_fields`]).

use super::bending::{add_bending_forces, bending_energy};
use super::law::{
    cauchy_green, deformation_gradient, pk1, pk1_to_nodal_forces, ElasticLaw, Law, LawResponse,
};
use super::maxwell_viscosity::{maxwell_update, MaxwellLanes, MaxwellState};
use super::mesh::corners;
use super::params::Model;
use super::reference::{FaceRef, Reference};
use super::tensor::{cross, sub3, Lanes, Mat32, Real, Sym2, LANES};
use super::volume::{add_area_forces, volume_about};
use serde::{Deserialize, Serialize};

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

/// One force pass of [`capsule_forces`]: the capsule, its Maxwell states (advanced by `dt`)
/// and the two force arrays it overwrites.
struct Pass<'a> {
    model: &'a Model,
    reference: &'a Reference,
    faces: &'a [[u32; 3]],
    x: &'a [[f64; 3]],
    states: &'a mut [MaxwellLanes],
    dt: f64,
    elastic: &'a mut [[f64; 3]],
    viscous: &'a mut [[f64; 3]],
}

#[inline(always)]
fn capsule_pass<L: ElasticLaw + ?Sized, const VISC: bool, const VOL: bool>(
    law: &L,
    p: Pass,
) -> CapsuleStats {
    let Pass {
        model,
        reference,
        faces,
        x,
        states,
        dt,
        elastic,
        viscous,
    } = p;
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

/// [`capsule_pass`] with the viscous and volume terms compiled in only where they act.
fn capsule_pass_dispatch<L: ElasticLaw + ?Sized>(law: &L, p: Pass) -> CapsuleStats {
    match (p.model.viscosity.is_active(), p.model.k_v != 0.0) {
        (true, true) => capsule_pass::<L, true, true>(law, p),
        (true, false) => capsule_pass::<L, true, false>(law, p),
        (false, true) => capsule_pass::<L, false, true>(law, p),
        (false, false) => capsule_pass::<L, false, false>(law, p),
    }
}

/// Membrane forces of ONE capsule (or open patch) with nodes `x`: overwrites `elastic`
/// (law + volume + area penalties) and `viscous` (Maxwell branch, advancing `states` by `dt`),
/// both of length `x.len()`. `states` holds the faces' Maxwell states in blocks of `LANES`
/// (⌈F/LANES⌉ blocks, see [`super::maxwell_viscosity::to_lanes`] and [`super::maxwell_viscosity::from_lanes`]). For an open patch set k_V = 0.
///
/// # Panics
/// If the lengths of `faces`, `reference.faces`, `states`, `x`, `elastic` and `viscous` do not
/// match, or a face index is out of range (meshes from a validated [`super::Template`] never are).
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
    let p = Pass {
        model,
        reference,
        faces,
        x,
        states,
        dt,
        elastic,
        viscous,
    };
    match &model.law {
        Law::Skalak(l) => capsule_pass_dispatch(l, p),
        Law::NeoHookean(l) => capsule_pass_dispatch(l, p),
        Law::Custom(l) => capsule_pass_dispatch(l.as_ref(), p),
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
