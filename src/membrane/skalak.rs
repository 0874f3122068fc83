//! Skalak membrane law in Krüger's convention (Skalak et al. 1973; Krüger, Varnik & Raabe 2011;
//! Guglietta et al. 2023, eq. 2.4; docs/design.md §1 and §3):
//!
//!   w = k_S/12 (I1² + 2 I1 − 2 I2) + k_α/12 I2²,
//!
//! per unit reference area, k_S the shear and k_α the area-dilatation modulus. Hence
//! ∂w/∂I1 = k_S/6 (I1 + 1), ∂w/∂I2 = (k_α I2 − k_S)/6.
//!
//! **Convention trap**: Barthès-Biesel writes W = G_s/4 (I1² + 2I1 − 2I2 + C I2²), so
//! k_S = 3 G_s and C = k_α/k_S. The principal Cauchy tensions are
//! T1 = (k_S/3)(λ1/λ2)[λ1² − 1 + C λ2²(λ1²λ2² − 1)] (and 1 ↔ 2).

use super::law::{invariants, pk2_from_invariant_derivatives, GenericLaw, LawResponse};
use super::tensor::{Real, Sym2};
use serde::{Deserialize, Serialize};

/// Skalak law with shear modulus `k_s` and area modulus `k_alpha` (lattice units, force/length).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Skalak {
    /// Shear modulus k_S.
    pub k_s: f64,
    /// Area-dilatation modulus k_α (= C·k_S).
    pub k_alpha: f64,
}

impl GenericLaw for Skalak {
    const NAME: &'static str = "skalak";
    #[inline(always)]
    fn eval<T: Real>(&self, c: Sym2<T>) -> LawResponse<T> {
        let (i1, i2) = invariants(c);
        let (ks, ka) = (T::splat(self.k_s), T::splat(self.k_alpha));
        let (two, six, twelve) = (T::splat(2.0), T::splat(6.0), T::splat(12.0));
        let w = ks / twelve * (i1 * i1 + two * i1 - two * i2) + ka / twelve * i2 * i2;
        let w1 = ks / six * (i1 + T::splat(1.0));
        let w2 = (ka * i2 - ks) / six;
        LawResponse {
            w,
            s: pk2_from_invariant_derivatives(c, w1, w2),
        }
    }
}
