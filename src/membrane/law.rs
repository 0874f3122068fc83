//! Membrane constitutive laws and the one routine that turns a first Piola–Kirchhoff stress
//! into nodal forces (docs/design.md §3).
//!
//! **Kinematics of one face** (linear triangle, reference data [`FaceRef`]): with current corner
//! positions x_i,
//!
//! * F = Σ_i x_i ⊗ ∇₀N_i (3×2), C = FᵀF (2×2),
//! * I1 = tr C − 2 = λ1² + λ2² − 2, I2 = det C − 1 = λ1²λ2² − 1, J = √det C = A/A0.
//!
//! A hyperelastic law with surface energy density w(I1, I2) per *reference* area gives the
//! second Piola–Kirchhoff stress S = 2 ∂w/∂C = 2 (∂w/∂I1 · 1 + ∂w/∂I2 · det C · C⁻¹) and the first
//! P = F·S. The energy of the face is W_f = A0 w, and its nodal forces are (since
//! dW_f = A0 P : dF and dF = dx_i ⊗ ∇₀N_i)
//!
//!   φ_i = −∂W_f/∂x_i = −A0 · P ∇₀N_i,
//!
//! the force the face exerts on vertex i (hence on the fluid there). Because Σ_i ∇₀N_i = 0 the
//! three forces sum to zero, and because F Pᵀ = F S Fᵀ is symmetric their torque vanishes. The
//! same routine [`pk1_to_nodal_forces`] serves every stress, elastic or viscous.

use super::reference::FaceRef;
use super::tensor::{gram, mat32_mul_sym, Lanes, Lanes32, Mat32, Real, Sym2, LANES32};

/// Energy density and stress returned by an [`ElasticLaw`] (per face, or per lane).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LawResponse<T = f64> {
    /// Energy density w per unit reference area.
    pub w: T,
    /// Second Piola–Kirchhoff stress S = 2 ∂w/∂C (symmetric, reference frame).
    pub s: Sym2<T>,
}

/// A hyperelastic membrane law: from the right Cauchy–Green tensor C (2×2, reference frame) to
/// the energy density and the second Piola–Kirchhoff stress.
pub trait ElasticLaw: Send + Sync {
    /// Energy density w(C) per reference area and S = 2 ∂w/∂C.
    fn response(&self, c: Sym2) -> LawResponse;

    /// The same for `LANES` faces at once. The default calls [`ElasticLaw::response`] lane by
    /// lane; the built-in laws override it with the same formulas on [`Lanes`] so that the
    /// force loop vectorises. Must agree bitwise with [`ElasticLaw::response`] per lane.
    fn response_lanes(&self, c: Sym2<Lanes>) -> LawResponse<Lanes> {
        let r: [LawResponse; crate::membrane::tensor::LANES] =
            std::array::from_fn(|l| self.response(c.lane(l)));
        LawResponse {
            w: Lanes::from_fn(|l| r[l].w),
            s: Sym2::gather(|l| r[l].s),
        }
    }

    /// The same for `LANES32` faces in f32 (the single-precision force pass). The default
    /// evaluates [`ElasticLaw::response`] in f64 lane by lane and rounds the result; the
    /// built-in laws override it with their formulas on [`Lanes32`].
    fn response_lanes32(&self, c: Sym2<Lanes32>) -> LawResponse<Lanes32> {
        let r: [LawResponse; LANES32] = std::array::from_fn(|l| {
            self.response(Sym2::new(
                f64::from(c.xx.0[l]),
                f64::from(c.xy.0[l]),
                f64::from(c.yy.0[l]),
            ))
        });
        LawResponse {
            w: Lanes32::from_fn(|l| r[l].w as f32),
            s: Sym2::new(
                Lanes32::from_fn(|l| r[l].s.xx as f32),
                Lanes32::from_fn(|l| r[l].s.xy as f32),
                Lanes32::from_fn(|l| r[l].s.yy as f32),
            ),
        }
    }

    /// Energy density only (default: from [`ElasticLaw::response`]).
    fn energy_density(&self, c: Sym2) -> f64 {
        self.response(c).w
    }

    /// Short name for logs and outputs.
    fn name(&self) -> &'static str;
}

/// A law written once, generically over one face (`f64`) or `LANES` faces ([`Lanes`], and
/// [`Lanes32`] in f32): it is an [`ElasticLaw`] whose paths are that one formula, so the two
/// f64 paths agree bitwise per lane.
pub trait GenericLaw: Send + Sync {
    /// Short name for logs and outputs ([`ElasticLaw::name`]).
    const NAME: &'static str;
    /// Energy density w(C) per reference area and S = 2 ∂w/∂C.
    fn eval<T: Real>(&self, c: Sym2<T>) -> LawResponse<T>;
}

impl<L: GenericLaw> ElasticLaw for L {
    #[inline(always)]
    fn response(&self, c: Sym2) -> LawResponse {
        self.eval(c)
    }
    #[inline(always)]
    fn response_lanes(&self, c: Sym2<Lanes>) -> LawResponse<Lanes> {
        self.eval(c)
    }
    #[inline(always)]
    fn response_lanes32(&self, c: Sym2<Lanes32>) -> LawResponse<Lanes32> {
        self.eval(c)
    }
    fn name(&self) -> &'static str {
        L::NAME
    }
}

/// Strain invariants (I1, I2) = (tr C − 2, det C − 1).
#[inline(always)]
pub fn invariants<T: Real>(c: Sym2<T>) -> (T, T) {
    (c.trace() - T::splat(2.0), c.det() - T::splat(1.0))
}

/// S = 2 (w1 · 1 + w2 · det C · C⁻¹) for a law written in the invariants, with w1 = ∂w/∂I1 and
/// w2 = ∂w/∂I2. Note det C · C⁻¹ = adj C = [[C_yy, −C_xy], [−C_xy, C_xx]].
#[inline(always)]
pub fn pk2_from_invariant_derivatives<T: Real>(c: Sym2<T>, w1: T, w2: T) -> Sym2<T> {
    let two = T::splat(2.0);
    Sym2::new(
        two * (w1 + w2 * c.yy),
        -(two * w2 * c.xy),
        two * (w1 + w2 * c.xx),
    )
}

/// Deformation gradient F = Σ_i x_i ⊗ ∇₀N_i of a face with current corners `x`.
#[inline(always)]
pub fn deformation_gradient<T: Real>(x: &[[T; 3]; 3], r: &FaceRef<T>) -> Mat32<T> {
    [
        deformation_row(x, r, 0),
        deformation_row(x, r, 1),
        deformation_row(x, r, 2),
    ]
}

/// Row `a` of [`deformation_gradient`] (a function, not a closure, so that it is always
/// inlined: LLVM left the closure out of line on f32 lanes).
#[inline(always)]
fn deformation_row<T: Real>(x: &[[T; 3]; 3], r: &FaceRef<T>, a: usize) -> [T; 2] {
    let g = &r.grad;
    [
        x[0][a] * g[0][0] + x[1][a] * g[1][0] + x[2][a] * g[2][0],
        x[0][a] * g[0][1] + x[1][a] * g[1][1] + x[2][a] * g[2][1],
    ]
}

/// Right Cauchy–Green tensor C = FᵀF.
#[inline(always)]
pub fn cauchy_green<T: Real>(f: &Mat32<T>) -> Sym2<T> {
    gram(f)
}

/// First Piola–Kirchhoff stress P = F·S.
#[inline(always)]
pub fn pk1<T: Real>(f: &Mat32<T>, s: Sym2<T>) -> Mat32<T> {
    mat32_mul_sym(f, s)
}

/// THE routine from stress to nodal forces: φ_i = −A0 · P ∇₀N_i for the three corners of a face.
/// φ_0 is formed as −φ_1 − φ_2 (Σ_i ∇₀N_i = 0), which saves a third of the work and makes the
/// face's net force vanish exactly.
#[inline(always)]
pub fn pk1_to_nodal_forces<T: Real>(p: &Mat32<T>, r: &FaceRef<T>) -> [[T; 3]; 3] {
    let [_, g1, g2] = r.grad;
    let m = -r.a0;
    let phi1 = [
        corner_force(m, &p[0], g1),
        corner_force(m, &p[1], g1),
        corner_force(m, &p[2], g1),
    ];
    let phi2 = [
        corner_force(m, &p[0], g2),
        corner_force(m, &p[1], g2),
        corner_force(m, &p[2], g2),
    ];
    let phi0 = [
        -(phi1[0] + phi2[0]),
        -(phi1[1] + phi2[1]),
        -(phi1[2] + phi2[2]),
    ];
    [phi0, phi1, phi2]
}

/// Component `m · (P_a · g)` of a corner force, from row `pa` of P (a function, not a closure,
/// so that it is always inlined).
#[inline(always)]
fn corner_force<T: Real>(m: T, pa: &[T; 2], g: [T; 2]) -> T {
    m * (pa[0] * g[0] + pa[1] * g[1])
}

/// The built-in elastic laws, as a closed enum so the force loops can be monomorphised (no
/// virtual call per face); [`Law::Custom`] takes any other [`ElasticLaw`].
#[derive(Clone)]
pub enum Law {
    /// [`super::skalak::Skalak`].
    Skalak(super::skalak::Skalak),
    /// [`super::neo_hookean::NeoHookean`].
    NeoHookean(super::neo_hookean::NeoHookean),
    /// Any other law.
    Custom(std::sync::Arc<dyn ElasticLaw>),
}

impl std::fmt::Debug for Law {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Law::Skalak(l) => write!(f, "{l:?}"),
            Law::NeoHookean(l) => write!(f, "{l:?}"),
            Law::Custom(l) => write!(f, "Custom({})", l.name()),
        }
    }
}

impl ElasticLaw for Law {
    #[inline(always)]
    fn response(&self, c: Sym2) -> LawResponse {
        match self {
            Law::Skalak(l) => l.response(c),
            Law::NeoHookean(l) => l.response(c),
            Law::Custom(l) => l.response(c),
        }
    }
    #[inline(always)]
    fn response_lanes(&self, c: Sym2<Lanes>) -> LawResponse<Lanes> {
        match self {
            Law::Skalak(l) => l.response_lanes(c),
            Law::NeoHookean(l) => l.response_lanes(c),
            Law::Custom(l) => l.response_lanes(c),
        }
    }
    #[inline(always)]
    fn response_lanes32(&self, c: Sym2<Lanes32>) -> LawResponse<Lanes32> {
        match self {
            Law::Skalak(l) => l.response_lanes32(c),
            Law::NeoHookean(l) => l.response_lanes32(c),
            Law::Custom(l) => l.response_lanes32(c),
        }
    }
    fn name(&self) -> &'static str {
        match self {
            Law::Skalak(l) => l.name(),
            Law::NeoHookean(l) => l.name(),
            Law::Custom(l) => l.name(),
        }
    }
}
