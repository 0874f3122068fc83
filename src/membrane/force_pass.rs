//! The membrane force pass of one capsule (docs/design.md §3): per face the deformation
//! gradient, the elastic law, the Maxwell branch and the volume term (`face_kernel`, generic
//! over one face or `LANES` faces), scattered into nodal forces in face order
//! ([`capsule_forces`]); the potential energy whose negative gradient the elastic forces are
//! ([`capsule_energy`]) and the per-face output fields ([`capsule_face_fields`]).

use super::bending::{add_bending_forces, bending_energy};
use super::law::{
    cauchy_green, deformation_gradient, pk1, pk1_to_nodal_forces, ElasticLaw, Law, LawResponse,
};
use super::maxwell_viscosity::{maxwell_increment, MaxwellLanes, MaxwellState};
use super::mesh::{block_faces, corner_lanes, corners};
use super::params::{ForcePrecision, Model};
use super::reference::{FaceRef, Reference};
use super::tensor::{cross, sub3, Lanes, Lanes32, Mat32, Real, Sym2, LANES, LANES32};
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
    /// New Maxwell stress a·S_M + ΔS_M.
    s_m: Sym2<T>,
    /// The step's increment ΔS_M of the Maxwell stress ([`maxwell_increment`]).
    s_inc: Sym2<T>,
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
        // = maxwell_update(gain, decay, s_m, c_prev, c), bit for bit, keeping the increment
        out.s_inc = maxwell_increment(gain, c_prev, c);
        out.s_m = s_m.scale(decay) + out.s_inc;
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
            s_inc: Sym2::new(z, z, z),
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
impl LaneIndex for Lanes32 {
    #[inline(always)]
    fn at(&self, l: usize) -> f64 {
        f64::from(self.0[l])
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

/// What both passes ([`capsule_pass`], [`capsule_pass32`]) do before their face loop: clear
/// the force arrays and take the volume first (one cheap pass, so that the volume force enters
/// the face loop). Returns the volume's origin o (the first node), V, the volume-force factor
/// −k_V (V − V0)/V0 and the accumulator.
#[inline(always)]
fn pass_start<'a>(
    model: &Model,
    reference: &Reference,
    faces: &[[u32; 3]],
    x: &[[f64; 3]],
    elastic: &'a mut [[f64; 3]],
    viscous: &'a mut [[f64; 3]],
) -> ([f64; 3], f64, f64, Accum<'a>) {
    elastic.iter_mut().for_each(|v| *v = [0.0; 3]);
    viscous.iter_mut().for_each(|v| *v = [0.0; 3]);
    let o = x.first().copied().unwrap_or([0.0; 3]);
    let volume = volume_about(x, faces, o);
    let v0 = reference.volume0;
    let vcoef = -model.k_v * (volume - v0) / v0;
    let acc = Accum {
        elastic,
        viscous,
        w: 0.0,
        area: 0.0,
    };
    (o, volume, vcoef, acc)
}

/// What both passes do after their face loop: the volume energy, the global-area and bending
/// forces (added to the elastic ones) and the capsule's scalars.
#[inline(always)]
fn pass_finish<const VOL: bool>(
    model: &Model,
    reference: &Reference,
    faces: &[[u32; 3]],
    x: &[[f64; 3]],
    acc: Accum,
    volume: f64,
) -> CapsuleStats {
    let Accum {
        elastic, w, area, ..
    } = acc;
    let v0 = reference.volume0;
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
    let visc = model.viscosity;
    let (decay, gain) = (visc.decay(dt), visc.gain(dt));
    let (o, volume, vcoef, mut acc) = pass_start(model, reference, faces, x, elastic, viscous);
    let o_l = o.map(Lanes::splat);
    let mut out = FaceOut::<Lanes>::zero();
    for (j, st) in states.iter_mut().enumerate() {
        let (fs, m) = block_faces(faces, j);
        let r = reference.lanes_of(j);
        let xl = corner_lanes(x, &fs);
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
        for (l, f) in fs.iter().enumerate().take(m) {
            acc.add::<Lanes, VISC>(f, r.a0.0[l], &out, l);
        }
    }
    pass_finish::<VOL>(model, reference, faces, x, acc, volume)
}

/// The f32 lanes of the `LANES` f64 lanes of `a` (lanes 0..8) and of `b` (lanes 8..16).
#[inline(always)]
fn join32(a: &Lanes, b: &Lanes) -> Lanes32 {
    Lanes32::from_fn(|l| if l < LANES { a.0[l] } else { b.0[l - LANES] } as f32)
}

/// [`join32`] of the three components of two f64 tensors.
#[inline(always)]
fn join_sym32(a: &Sym2<Lanes>, b: &Sym2<Lanes>) -> Sym2<Lanes32> {
    Sym2::new(
        join32(&a.xx, &b.xx),
        join32(&a.xy, &b.xy),
        join32(&a.yy, &b.yy),
    )
}

/// Lanes `half·LANES ..` of an f32 lane vector as f64 lanes.
#[inline(always)]
fn half64(v: &Lanes32, half: usize) -> Lanes {
    Lanes::from_fn(|l| f64::from(v.0[half * LANES + l]))
}

/// The single-precision twin of [`capsule_pass`] (`force_precision = "f32"`): the same
/// [`face_kernel`] on [`Lanes32`], `LANES32` faces (two Maxwell blocks) at a time.
///
/// What is f32 and what is not, and why:
/// * The corners enter relative to the face's own first corner, x_k − x_0, formed in f64 and
///   then rounded: the edge vectors keep f32's relative precision (~6e-8) whatever the absolute
///   position (at |x| ≈ 128 the rounding of x itself would cost ~1e-5 of a unit edge). F is
///   translation-invariant (Σ_i ∇₀N_i = 0), so only the volume term needs the capsule origin o,
///   passed as o − x_0 per face.
/// * Nodal forces, the energy and area sums and the Maxwell states stay f64: the scatter adds
///   each face's f32 forces into f64 nodal sums in face order (as in f64), and the state is
///   advanced as a·S_M (f64) + ΔS_M, with only the step's increment ΔS_M from f32. The state's
///   memory over t_M/Δt steps therefore gathers no f32 rounding; C_prev holds the f32 C exactly.
#[inline(always)]
fn capsule_pass32<L: ElasticLaw + ?Sized, const VISC: bool, const VOL: bool>(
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
    let visc = model.viscosity;
    let (decay, gain) = (visc.decay(dt), visc.gain(dt));
    let (o, volume, vcoef, mut acc) = pass_start(model, reference, faces, x, elastic, viscous);
    let n = faces.len();
    let mut out = FaceOut::<Lanes32>::zero();
    let pre = reference.lanes32.len() == n / LANES32;
    let decay_l = Lanes::splat(decay);
    for (j, st) in states.chunks_mut(LANES32 / LANES).enumerate() {
        let base = j * LANES32;
        let m = LANES32.min(n - base);
        // padding lanes repeat the last face; they are neither scattered nor stored
        let fs: [[u32; 3]; LANES32] = std::array::from_fn(|l| faces[(base + l).min(n - 1)]);
        let a0: [f64; LANES32] = std::array::from_fn(|l| reference.faces[(base + l).min(n - 1)].a0);
        let r = if pre && m == LANES32 {
            reference.lanes32[j]
        } else {
            FaceRef::gather32(&std::array::from_fn(|l| {
                reference.faces[(base + l).min(n - 1)]
            }))
        };
        // Corners relative to the first one, and the capsule origin relative to it, written
        // lane by lane (a temporary array of all corners costs a store-forwarding stall per
        // face).
        let mut xl = [[Lanes32::splat(0.0); 3]; 3];
        let mut o_l = [Lanes32::splat(0.0); 3];
        for (l, f) in fs.iter().enumerate() {
            let [p0, p1, p2] = corners(x, f);
            for d in 0..3 {
                xl[1][d].0[l] = (p1[d] - p0[d]) as f32;
                xl[2][d].0[l] = (p2[d] - p0[d]) as f32;
                o_l[d].0[l] = (o[d] - p0[d]) as f32;
            }
        }
        let (s_m, c_prev) = match &*st {
            [a, b] => (join_sym32(&a.s_m, &b.s_m), join_sym32(&a.c_prev, &b.c_prev)),
            [a] => (join_sym32(&a.s_m, &a.s_m), join_sym32(&a.c_prev, &a.c_prev)),
            _ => unreachable!("chunks of one or two blocks"),
        };
        face_kernel::<Lanes32, VISC, VOL>(
            &mut out,
            |c| law.response_lanes32(c),
            &r,
            &xl,
            o_l,
            Lanes32::splat(vcoef),
            s_m,
            c_prev,
            Lanes32::splat(gain),
            Lanes32::splat(decay),
        );
        for (h, sb) in st.iter_mut().enumerate() {
            if VISC {
                let inc = Sym2::new(
                    half64(&out.s_inc.xx, h),
                    half64(&out.s_inc.xy, h),
                    half64(&out.s_inc.yy, h),
                );
                sb.s_m = sb.s_m.scale(decay_l) + inc;
            }
            sb.c_prev = Sym2::new(
                half64(&out.c.xx, h),
                half64(&out.c.xy, h),
                half64(&out.c.yy, h),
            );
        }
        for l in 0..m {
            acc.add::<Lanes32, VISC>(&fs[l], a0[l], &out, l);
        }
    }
    pass_finish::<VOL>(model, reference, faces, x, acc, volume)
}

/// [`capsule_pass`] (or [`capsule_pass32`] for `force_precision = "f32"`) with the viscous and
/// volume terms compiled in only where they act.
fn capsule_pass_dispatch<L: ElasticLaw + ?Sized>(law: &L, p: Pass) -> CapsuleStats {
    let (visc, vol) = (p.model.viscosity.is_active(), p.model.k_v != 0.0);
    match (p.model.precision, visc, vol) {
        (ForcePrecision::F64, true, true) => capsule_pass::<L, true, true>(law, p),
        (ForcePrecision::F64, true, false) => capsule_pass::<L, true, false>(law, p),
        (ForcePrecision::F64, false, true) => capsule_pass::<L, false, true>(law, p),
        (ForcePrecision::F64, false, false) => capsule_pass::<L, false, false>(law, p),
        (ForcePrecision::F32, true, true) => capsule_pass32::<L, true, true>(law, p),
        (ForcePrecision::F32, true, false) => capsule_pass32::<L, true, false>(law, p),
        (ForcePrecision::F32, false, true) => capsule_pass32::<L, false, true>(law, p),
        (ForcePrecision::F32, false, false) => capsule_pass32::<L, false, false>(law, p),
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

#[cfg(test)]
mod tests {
    //! The single-precision face kernel against the f64 one and against finite differences of
    //! the (f64) energy. The bounds are f32's round-off carried through the kernel: the edge
    //! vectors and ∇₀N carry ~6e-8 relative, C − 1 of a strain ε loses a factor 1/ε of it to
    //! cancellation, and a nodal force, the sum of its faces' forces, partly cancels too. The
    //! measured errors (printed with `--nocapture`) are ~1e-6 of the largest force at ε ≈ 0.1
    //! and grow as 1/ε; the asserts leave a factor of 3–5 above them.
    use super::*;
    use crate::membrane::maxwell_viscosity::{from_lanes, to_lanes};
    use crate::membrane::mesh::Mesh;
    use crate::membrane::params::{LawKind, MembraneParams};

    type V3 = [f64; 3];

    /// An icosphere of radius `r` about `centre`, stretched by (1 + 0.15 s, 1 − 0.05 s,
    /// 1 − 0.1 s) and sheared by `shear` (x += shear·z) about its centre, with a deterministic
    /// ripple of 2 s % of r per node: strains of order 0.1 s.
    fn deformed(m: &Mesh, centre: V3, r: f64, s: f64, shear: f64) -> Vec<V3> {
        m.vertices
            .iter()
            .enumerate()
            .map(|(i, v)| {
                let p = sub3(*v, centre);
                let rip = 0.02 * s * r * ((i as f64) * 1.7).sin();
                let q = [
                    (1.0 + 0.15 * s) * p[0] + shear * p[2] + rip,
                    (1.0 - 0.05 * s) * p[1] - 0.5 * rip,
                    (1.0 - 0.1 * s) * p[2] + 0.3 * rip,
                ];
                [q[0] + centre[0], q[1] + centre[1], q[2] + centre[2]]
            })
            .collect()
    }

    fn params(law: LawKind, precision: ForcePrecision) -> MembraneParams {
        let base = match law {
            LawKind::Skalak => MembraneParams::skalak(0.005, 0.01),
            LawKind::NeoHookean => MembraneParams::neo_hookean(0.005),
        };
        MembraneParams {
            mu_m: 0.5,
            e_m: Some(0.05),
            k_v: 0.02,
            force_precision: precision,
            ..base
        }
    }

    /// Elastic and viscous forces, stats and Maxwell states after one pass per position set in
    /// `steps` (the viscous branch from rest at the reference).
    fn run(
        p: &MembraneParams,
        m: &Mesh,
        reference: &Reference,
        steps: &[Vec<V3>],
    ) -> (Vec<V3>, Vec<V3>, CapsuleStats, Vec<MaxwellState>) {
        let model = Model::new(p);
        let nf = m.faces.len();
        let mut st = to_lanes(&vec![MaxwellState::at_rest(Sym2::IDENTITY); nf]);
        let n = m.vertices.len();
        let (mut e, mut v) = (vec![[0.0; 3]; n], vec![[0.0; 3]; n]);
        let mut stats = CapsuleStats::default();
        for x in steps {
            stats = capsule_forces(&model, reference, &m.faces, x, &mut st, 1.0, &mut e, &mut v);
        }
        (e, v, stats, from_lanes(&st, nf))
    }

    fn max_abs(f: &[V3]) -> f64 {
        f.iter().flatten().fold(0.0, |a, v| a.max(v.abs()))
    }

    /// max_i |a_i − b_i| / max_i |b_i|.
    fn rel_err(a: &[V3], b: &[V3]) -> f64 {
        let d = a
            .iter()
            .flatten()
            .zip(b.iter().flatten())
            .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
        d / max_abs(b)
    }

    /// The f32 kernel against the f64 one on a 980-face capsule (an odd number of Maxwell
    /// blocks and a padded last block) far from the origin, both laws, elastic + Maxwell +
    /// volume over three steps of motion, at strains of ~0.1 and ~0.01 (scale s = 1, 0.1):
    /// forces within 3e-6/s of the largest force, the stored Maxwell stress within 3e-6/s of
    /// its largest component, energy and area within 1e-6/s (measured: 8e-7, 5e-7, 6e-7, 9e-8
    /// at s = 1; 4e-6, 3e-6, 6e-6, 5e-7 at s = 0.1, the 1/ε of the cancellation in C − 1), and
    /// the volume bitwise (it is computed in f64).
    #[test]
    fn membrane_f32_forces_match_f64() {
        let (r, centre) = (8.0, [120.3, 97.1, 64.7]);
        let m = Mesh::icosphere(7, r, centre).unwrap();
        let reference = Reference::new(&m.vertices, &m.faces);
        for (law, strain) in [
            (LawKind::Skalak, 1.0),
            (LawKind::NeoHookean, 1.0),
            (LawKind::Skalak, 0.1),
        ] {
            let steps: Vec<Vec<V3>> = [0.0, 0.002, 0.004]
                .iter()
                .map(|&s| deformed(&m, centre, r, strain, (0.1 + s) * strain))
                .collect();
            let p64 = params(law, ForcePrecision::F64);
            let p32 = params(law, ForcePrecision::F32);
            let (e64, v64, s64, m64) = run(&p64, &m, &reference, &steps);
            let (e32, v32, s32, m32) = run(&p32, &m, &reference, &steps);
            let (ee, ev) = (rel_err(&e32, &e64), rel_err(&v32, &v64));
            let sm =
                |s: &[MaxwellState]| -> Vec<V3> { s.iter().map(|s| s.s_m.to_array()).collect() };
            let es = rel_err(&sm(&m32), &sm(&m64));
            let ew = (s32.elastic_energy / s64.elastic_energy - 1.0).abs();
            let ea = (s32.area / s64.area - 1.0).abs();
            eprintln!(
                "{law:?}, strain scale {strain}: elastic {ee:.2e}, viscous {ev:.2e}, S_M {es:.2e}, energy {ew:.2e}, area {ea:.2e}"
            );
            assert!(
                max_abs(&v64) > 1e-3 * max_abs(&e64),
                "viscous forces too small to test"
            );
            let (bound, bound_sum) = (3e-6 / strain, 1e-6 / strain);
            assert!(
                ee < bound && ev < bound && es < bound,
                "{law:?}, {strain}: {ee:e} {ev:e} {es:e}"
            );
            assert!(
                ew < bound_sum && ea < bound_sum,
                "{law:?}, {strain}: energy {ew:e}, area {ea:e}"
            );
            assert_eq!(s32.volume, s64.volume);
        }
    }

    /// The f32 elastic forces are −∂W/∂x of the f64 energy (central differences, every
    /// component of every node, with the volume term), within 3e-6 of the largest force
    /// (measured 6e-7 and 7e-7; the f64 kernel meets 1e-6 in tests/membrane.rs, and the
    /// differences' own error is ~1e-9 here).
    #[test]
    fn membrane_f32_forces_match_finite_differences() {
        let (r, centre) = (2.0, [100.0, -60.0, 40.0]);
        let m = Mesh::icosphere(3, r, centre).unwrap();
        let reference = Reference::new(&m.vertices, &m.faces);
        let x = deformed(&m, centre, r, 1.0, 0.1);
        for law in [LawKind::Skalak, LawKind::NeoHookean] {
            let p = MembraneParams {
                mu_m: 0.0,
                e_m: None,
                ..params(law, ForcePrecision::F32)
            };
            let model = Model::new(&p);
            let (f, _, _, _) = run(&p, &m, &reference, std::slice::from_ref(&x));
            let fmax = max_abs(&f);
            let h = 1e-5;
            let mut y = x.clone();
            let mut worst: f64 = 0.0;
            for i in 0..x.len() {
                for d in 0..3 {
                    y[i][d] = x[i][d] + h;
                    let ep = capsule_energy(&model, &reference, &m.faces, &y);
                    y[i][d] = x[i][d] - h;
                    let em = capsule_energy(&model, &reference, &m.faces, &y);
                    y[i][d] = x[i][d];
                    worst = worst.max((-(ep - em) / (2.0 * h) - f[i][d]).abs() / fmax);
                }
            }
            eprintln!("{law:?}: f32 forces against finite differences {worst:.2e}");
            assert!(worst < 3e-6, "{law:?}: relative error {worst:e}");
        }
    }

    /// The f32 kernel takes corners relative to each face's first corner, so moving the
    /// capsule from the origin to (128, 128, 128) does not cost digits: the error against f64
    /// stays within 2× (and 3e-6) of that at the origin (measured: 7.4e-7 at both). Absolute coordinates rounded to f32
    /// would add ~1e-5 of a unit edge, ×1/ε through C − 1.
    #[test]
    fn membrane_f32_forces_do_not_depend_on_position() {
        let r = 8.0;
        let mut errs = Vec::new();
        for centre in [[0.0; 3], [128.0; 3]] {
            let m = Mesh::icosphere(7, r, centre).unwrap();
            let reference = Reference::new(&m.vertices, &m.faces);
            let x = vec![deformed(&m, centre, r, 1.0, 0.1)];
            let p = |fp| MembraneParams {
                mu_m: 0.0,
                e_m: None,
                ..params(LawKind::Skalak, fp)
            };
            let (e64, ..) = run(&p(ForcePrecision::F64), &m, &reference, &x);
            let (e32, ..) = run(&p(ForcePrecision::F32), &m, &reference, &x);
            errs.push(rel_err(&e32, &e64));
        }
        eprintln!(
            "f32 error at the origin {:.2e}, at 128 {:.2e}",
            errs[0], errs[1]
        );
        assert!(
            errs[1] < 2.0 * errs[0].max(1e-7) && errs[1] < 3e-6,
            "{errs:?}"
        );
    }
}
