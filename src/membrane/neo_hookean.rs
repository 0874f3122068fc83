//! Neo-Hookean (zero-thickness, incompressible-bulk) membrane law, strain-softening, with the
//! same small-strain moduli as Skalak with C = 1 (Ramanujan & Pozrikidis 1998; Barthès-Biesel,
//! Diaz & Dhenin 2002; docs/design.md §3):
//!
//!   w = k_S/6 (I1 − 1 + 1/(I2 + 1)),
//!
//! so ∂w/∂I1 = k_S/6, ∂w/∂I2 = −k_S/(6 (I2 + 1)²). With G_s = k_S/3 the principal tensions are
//! T1 = G_s/(λ1λ2) (λ1² − 1/(λ1λ2)²).

use super::law::{invariants, pk2_from_invariant_derivatives, GenericLaw, LawResponse};
use super::tensor::{Real, Sym2};
use serde::{Deserialize, Serialize};

/// Neo-Hookean law with shear modulus `k_s`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct NeoHookean {
    /// Shear modulus k_S (Krüger convention, = 3 G_s).
    pub k_s: f64,
}

impl GenericLaw for NeoHookean {
    const NAME: &'static str = "neo_hookean";
    #[inline(always)]
    fn eval<T: Real>(&self, c: Sym2<T>) -> LawResponse<T> {
        let (i1, i2) = invariants(c);
        let one = T::splat(1.0);
        let j2 = i2 + one;
        let k6 = T::splat(self.k_s) / T::splat(6.0);
        let w = k6 * (i1 - one + one / j2);
        let w2 = -(k6 / (j2 * j2));
        LawResponse {
            w,
            s: pk2_from_invariant_derivatives(c, k6, w2),
        }
    }
}
