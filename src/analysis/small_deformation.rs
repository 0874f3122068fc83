//! Small-deformation theory of a viscoelastic capsule in simple shear: the first-order
//! steady shape of an initially spherical capsule of radius a whose membrane is a linear
//! elastic solid (surface shear modulus G, area modulus K) in parallel with a surface
//! viscosity (μ_s = μ_d = μ_m, the project's Kelvin–Voigt law τ_v = 2μ_m ė, optionally
//! through the Maxwell branch of relaxation time t_M), inner and outer viscosity equal (λ = 1).
//! The classical analysis is Barthès-Biesel & Sgaier (1985); this is our own derivation,
//! written out in docs/validation.md, and the check of θ(Bq) in `tests/small_deformation.rs`.
//!
//! Derivation in short (units a = μ = γ̇ = 1; u∞ = E·x + W·x, x flow, z gradient):
//! - the l = 2 membrane displacement is ξ = (n·R·n) n + (I − nn)·T·n for two symmetric
//!   traceless tensors R, T; its linear strain gives the membrane load
//!   f = (n·F_r·n) n + (I − nn)·F_t·n with F_r = −2K̃(2R − 3T), F_t = 2K̃(2R − 3T) − 4G̃T;
//! - for λ = 1 the membrane velocity is E·n plus the single layer of f, which maps the two
//!   l = 2 parts as u_r = (4F_r + 3F_t)/35, u_t = (2F_r + 5F_t)/35 (4/35 is the λ = 1 drop's
//!   relaxation rate over its curvature load; the whole matrix was checked by quadrature);
//! - a lab-steady shape turns in the frame of the tank-treading material: the material rate
//!   of R is −[W, R]. In the shear plane, with z = x₁ + i x₂ for x₁(xz + zx) + x₂(xx − zz),
//!   −[W, ·] is multiplication by −i, so every rate is −i times its tensor and the
//!   viscosity enters as complex moduli K̃ = K + μ_m (−i)/(1 − i t_M), G̃ = G + the same.
//!
//! The two complex equations −i r = e + u_r, −i t = e + u_t (e = ½, E's xz amplitude) are
//! solved exactly here; to first order in Ca they give, with k = K/G,
//!
//!   D = 15 Ca (3k + 1)/(8k)                                  = (25/4) Ca  (k = 3)
//!   π/4 − θ = 3 Ca (16 Bq + 3k(k(16 Bq + 55) + 45) + 50) / (32 k (3k + 1))
//!           = Ca (97/16 + 7/5 Bq)                           (k = 3)
//!
//! in this project's Ca = μγ̇a/k_S. Linearised, the Skalak energy k_S/12 (I₁² + 2I₁ − 2I₂) +
//! k_α/12 I₂² is G = k_S/3 and K = (k_S + 2k_α)/3, so k = 1 + 2k_α/k_S (3 at k_α = k_S).
//! D is independent of Bq at this order, θ is not.

use nalgebra::Complex;

type C64 = Complex<f64>;

/// The first-order steady shape: Taylor deformation and inclination (radians from the flow
/// direction towards the gradient direction).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SteadyShape {
    pub deformation: f64,
    pub inclination: f64,
}

/// The membrane of [`steady_shape`], in the project's units: `capillary` = μγ̇a/k_S,
/// `boussinesq` = μ_m/(μa), `area_over_shear` = K/G (3 for Skalak with C = 1 and for
/// neo-Hookean), `maxwell_time` = t_M γ̇ (0: the Kelvin–Voigt limit).
#[derive(Clone, Copy, Debug)]
pub struct Membrane {
    pub capillary: f64,
    pub boussinesq: f64,
    pub area_over_shear: f64,
    pub maxwell_time: f64,
}

/// The single layer of λ = 1 on the l = 2 parts of a force density on the unit sphere
/// (μ = 1): [u_r, u_t] = S [F_r, F_t].
pub const SINGLE_LAYER: [[f64; 2]; 2] = [[4.0 / 35.0, 3.0 / 35.0], [2.0 / 35.0, 5.0 / 35.0]];

/// The linear theory's steady shape (module docs), solved without expanding in Ca; it agrees
/// with the first-order closed forms to O(Ca²).
pub fn steady_shape(m: &Membrane) -> SteadyShape {
    let g = 1.0 / (3.0 * m.capillary);
    let k = m.area_over_shear * g;
    let i = C64::new(0.0, 1.0);
    // the rate operator is −i; the Maxwell branch S + t_M Ṡ = μ_m ė gives μ_m (−i)/(1 − i t_M)
    let visc = m.boussinesq * (-i) / (C64::new(1.0, 0.0) - i * m.maxwell_time);
    let (kt, gt) = (k + visc, g + visc);
    let s = SINGLE_LAYER;
    let e = C64::new(0.5, 0.0);
    // −i r = e + s_rr F_r + s_rt F_t,  −i t = e + s_tr F_r + s_tt F_t,
    // F_r = −2K̃(2r − 3t), F_t = 2K̃(2r − 3t) − 4G̃ t: linear in (r, t)
    let fr = [-4.0 * kt, 6.0 * kt];
    let ft = [4.0 * kt, -6.0 * kt - 4.0 * gt];
    let row = |a: usize| -> [C64; 2] {
        let (sr, st) = (s[a][0], s[a][1]);
        [sr * fr[0] + st * ft[0], sr * fr[1] + st * ft[1]]
    };
    // (row − (−i) δ) (r, t) = −e
    let (r0, r1) = (row(0), row(1));
    let a = [[r0[0] + i, r0[1]], [r1[0], r1[1] + i]];
    let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
    let r = (-e * a[1][1] + e * a[0][1]) / det;
    // R = x₁(xz + zx) + x₂(xx − zz): in-plane eigenvalues ±|r|, major axis at ½ atan2(x₁, x₂)
    SteadyShape {
        deformation: r.norm(),
        inclination: 0.5 * r.re.atan2(r.im),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_4;

    fn shape(capillary: f64, boussinesq: f64, k: f64, maxwell_time: f64) -> SteadyShape {
        steady_shape(&Membrane {
            capillary,
            boussinesq,
            area_over_shear: k,
            maxwell_time,
        })
    }

    /// As Ca → 0 the exact solve approaches the first-order closed forms (derived apart, by
    /// series expansion): D/Ca → 15(3k + 1)/(8k) (25/4 at k = 3, the classical result for
    /// Skalak C = 1 and neo-Hookean membranes) and (π/4 − θ)/Ca → the closed form, for every Bq;
    /// the remainder is O(Ca), so 10⁻⁴ at Ca = 10⁻⁵.
    #[test]
    fn small_deformation_limits_are_the_closed_forms() {
        let ca = 1e-5;
        for k in [3.0, 5.0, 1.5] {
            for bq in [0.0, 1.0, 2.0, 5.0, 50.0] {
                let s = shape(ca, bq, k, 0.0);
                let d = 15.0 * (3.0 * k + 1.0) / (8.0 * k);
                let th = 3.0 * (16.0 * bq + 3.0 * k * (k * (16.0 * bq + 55.0) + 45.0) + 50.0)
                    / (32.0 * k * (3.0 * k + 1.0));
                assert!(
                    (s.deformation / ca - d).abs() < 1e-3 * d,
                    "k {k} Bq {bq}: {s:?}"
                );
                assert!(
                    ((FRAC_PI_4 - s.inclination) / ca - th).abs() < 1e-3 * th,
                    "k {k} Bq {bq}: {s:?} against {th}"
                );
            }
        }
        let s = shape(ca, 5.0, 3.0, 0.0);
        assert!((s.deformation / ca - 6.25).abs() < 1e-3);
        let slope = (FRAC_PI_4 - s.inclination) / ca;
        assert!((slope - (97.0 / 16.0 + 1.4 * 5.0)).abs() < 1e-2, "{slope}");
    }

    /// A Maxwell branch much slower than the shear is a spring E_M = μ_m/t_M added to both
    /// moduli: the capsule is then the elastic one with G' = G + E_M, K' = K + E_M.
    #[test]
    fn small_deformation_slow_maxwell_branch_is_a_spring() {
        let (ca, bq, tm) = (0.01, 2.0, 1e6);
        let s = shape(ca, bq, 3.0, tm);
        // G = 1/(3Ca), E_M = Bq/t_M ⇒ G' = G + E_M, k' = (3G + E_M)/(G + E_M)
        let g = 1.0 / (3.0 * ca);
        let e_m = bq / tm;
        let e = shape(
            1.0 / (3.0 * (g + e_m)),
            0.0,
            (3.0 * g + e_m) / (g + e_m),
            0.0,
        );
        assert!((s.deformation - e.deformation).abs() < 1e-9, "{s:?} {e:?}");
        assert!((s.inclination - e.inclination).abs() < 1e-9, "{s:?} {e:?}");
        // a fast branch is the dashpot
        let f = shape(ca, bq, 3.0, 1e-9);
        let kv = shape(ca, bq, 3.0, 0.0);
        assert!((f.inclination - kv.inclination).abs() < 1e-9);
        // and viscosity turns the capsule towards the flow
        assert!(kv.inclination < shape(ca, 0.0, 3.0, 0.0).inclination - 0.02);
    }
}
