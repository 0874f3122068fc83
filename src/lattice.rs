//! The D3Q19 velocity set and the per-cell BGK mathematics: equilibrium, moments and the Guo
//! forcing term, as small pure functions apart from the loops that apply them (docs/design.md §2).
//!
//! Populations are handled *shifted* by their rest weights, f̃_i = f_i − w_i ρ0 with ρ0 = 1
//! (FluidX3D's "DDF shifting", Lehmann 2022). Every formula below is written for shifted
//! populations; the shift is exact algebra, and it keeps the O(10⁻³) deviations of the paper's
//! flows representable in f32 storage.
//!
//! Sources: Qian, d'Humières & Lallemand (1992) for the equilibrium; Guo, Zheng & Shi (2002),
//! Phys. Rev. E 65 046308, for the forcing term and the half-force velocity.

// Lane-wise loops over fixed-size arrays read best with an index.
#![allow(clippy::needless_range_loop)]

/// Repeats `$body` for each direction with `$i` a *constant* 0..19, so that C[$i] and W[$i] fold
/// into the code: LLVM will not fully unroll a 19-way loop body this large by itself, and a
/// rolled loop turns every `dot` into runtime branches.
#[macro_export]
macro_rules! for_each_q {
    ($i:ident, $body:block) => {{
        $crate::for_each_q!(@ $i, $body, 0 1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16 17 18);
    }};
    (@ $i:ident, $body:block, $($n:literal)*) => {
        $({
            const $i: usize = $n;
            $body
        })*
    };
}

/// Number of discrete velocities.
pub const Q: usize = 19;

/// Squared lattice speed of sound, c_s² = 1/3.
pub const CS2: f64 = 1.0 / 3.0;

/// Discrete velocities: rest, the 6 faces, then the 12 edges in opposite pairs.
pub const C: [[i32; 3]; Q] = [
    [0, 0, 0],
    [1, 0, 0],
    [-1, 0, 0],
    [0, 1, 0],
    [0, -1, 0],
    [0, 0, 1],
    [0, 0, -1],
    [1, 1, 0],
    [-1, -1, 0],
    [1, -1, 0],
    [-1, 1, 0],
    [1, 0, 1],
    [-1, 0, -1],
    [1, 0, -1],
    [-1, 0, 1],
    [0, 1, 1],
    [0, -1, -1],
    [0, 1, -1],
    [0, -1, 1],
];

/// Discrete velocities as floats (for the arithmetic).
pub const CF: [[f64; 3]; Q] = {
    let mut out = [[0.0; 3]; Q];
    let mut i = 0;
    while i < Q {
        out[i] = [C[i][0] as f64, C[i][1] as f64, C[i][2] as f64];
        i += 1;
    }
    out
};

const W0: f64 = 1.0 / 3.0;
const W1: f64 = 1.0 / 18.0;
const W2: f64 = 1.0 / 36.0;

/// Lattice weights: 1/3 rest, 1/18 faces, 1/36 edges.
pub const W: [f64; Q] = [
    W0, W1, W1, W1, W1, W1, W1, W2, W2, W2, W2, W2, W2, W2, W2, W2, W2, W2, W2,
];

/// Index of the opposite velocity, `c_OPP[i]` = −c_i.
pub const OPP: [usize; Q] = [
    0, 2, 1, 4, 3, 6, 5, 8, 7, 10, 9, 12, 11, 14, 13, 16, 15, 18, 17,
];

/// The arithmetic the per-cell functions need: implemented for `f64` (one cell) and for
/// [`Lanes`] (a block of cells at once, which LLVM maps onto vector registers), so the kernel
/// and the tests run the very same formulas.
pub trait Num:
    Copy
    + std::ops::Add<Output = Self>
    + std::ops::Sub<Output = Self>
    + std::ops::Mul<Output = Self>
    + std::ops::Mul<f64, Output = Self>
    + std::ops::AddAssign
{
    fn splat(v: f64) -> Self;
    fn recip(self) -> Self;
    /// self · a + b, fused (one rounding; IEEE fma, so identical on every machine).
    fn mul_add(self, a: Self, b: Self) -> Self;
}

impl Num for f64 {
    #[inline(always)]
    fn splat(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn recip(self) -> Self {
        1.0 / self
    }
    #[inline(always)]
    fn mul_add(self, a: Self, b: Self) -> Self {
        f64::mul_add(self, a, b)
    }
}

/// Defines a lane type: `L` cells processed in lock-step, one `$e` value per lane, with the
/// element-wise arithmetic of [`Num`] (constants given as f64 are rounded to `$e` once).
macro_rules! lanes_type {
    ($(#[$doc:meta])* $name:ident, $e:ty) => {
        $(#[$doc])*
        #[derive(Clone, Copy, Debug, PartialEq)]
        pub struct $name<const L: usize>(pub [$e; L]);

        lanes_type!(@op $name, Add, add, +);
        lanes_type!(@op $name, Sub, sub, -);
        lanes_type!(@op $name, Mul, mul, *);

        impl<const L: usize> std::ops::Mul<f64> for $name<L> {
            type Output = Self;
            #[inline(always)]
            fn mul(self, o: f64) -> Self {
                let o = o as $e;
                let mut r = self.0;
                for v in r.iter_mut() {
                    *v *= o;
                }
                $name(r)
            }
        }

        impl<const L: usize> std::ops::AddAssign for $name<L> {
            #[inline(always)]
            fn add_assign(&mut self, o: Self) {
                for l in 0..L {
                    self.0[l] += o.0[l];
                }
            }
        }

        impl<const L: usize> Num for $name<L> {
            #[inline(always)]
            fn splat(v: f64) -> Self {
                $name([v as $e; L])
            }
            #[inline(always)]
            fn recip(self) -> Self {
                let mut r = self.0;
                for v in r.iter_mut() {
                    *v = 1.0 / *v;
                }
                $name(r)
            }
            #[inline(always)]
            fn mul_add(self, a: Self, b: Self) -> Self {
                let mut r = self.0;
                for l in 0..L {
                    r[l] = <$e>::mul_add(self.0[l], a.0[l], b.0[l]);
                }
                $name(r)
            }
        }
    };
    (@op $name:ident, $tr:ident, $f:ident, $op:tt) => {
        impl<const L: usize> std::ops::$tr for $name<L> {
            type Output = Self;
            #[inline(always)]
            fn $f(self, o: Self) -> Self {
                let mut r = self.0;
                for l in 0..L {
                    r[l] = self.0[l] $op o.0[l];
                }
                $name(r)
            }
        }
    };
}

lanes_type!(
    /// `L` cells processed in lock-step, one f64 value per lane.
    Lanes, f64
);
lanes_type!(
    /// `L` cells processed in lock-step, one f32 value per lane (the arithmetic of f32 storage).
    Lanes32, f32
);

/// c·v for a lattice velocity c ∈ {−1, 0, 1}³, written with adds only: after unrolling over
/// the 19 velocities the branches fold away (a multiply by 0.0 would not, NaN rules forbid it).
#[inline(always)]
fn dot<T: Num>(c: &[i32; 3], v: &[T; 3]) -> T {
    let mut acc = T::splat(0.0);
    let mut first = true;
    for a in 0..3 {
        match (c[a], first) {
            (1, true) => acc = v[a],
            (1, false) => acc += v[a],
            (-1, _) => acc = acc - v[a],
            _ => continue,
        }
        first = false;
    }
    acc
}

/// Density deviation δρ = ρ − 1 and momentum j = Σ c_i f_i of shifted populations.
// The unrolled blocks of `for_each_q!` make some comparisons and indices constant.
#[allow(clippy::absurd_extreme_comparisons, clippy::out_of_bounds_indexing)]
#[inline(always)]
pub fn moments<T: Num>(f: &[T; Q]) -> (T, [T; 3]) {
    // Pairs of opposite directions: their sum feeds δρ, their difference the momentum.
    debug_assert!((1..Q).step_by(2).all(|i| OPP[i] == i + 1));
    let mut drho = f[0];
    let mut j = [T::splat(0.0); 3];
    for_each_q!(I, {
        if I % 2 == 1 {
            const J: usize = I + 1;
            drho += f[I] + f[J];
            let d = f[I] - f[J];
            for a in 0..3 {
                if C[I][a] == 1 {
                    j[a] += d;
                } else if C[I][a] == -1 {
                    j[a] = j[a] - d;
                }
            }
        }
    });
    (drho, j)
}

/// Shifted equilibrium of direction i: f_i^eq − w_i = w_i [δρ + ρ (3 c·u + 9/2 (c·u)² − 3/2 u²)],
/// with `usq15` = 3/2 u² precomputed.
#[inline(always)]
pub fn equilibrium_shifted_i<T: Num>(i: usize, drho: T, rho: T, u: &[T; 3], usq15: T) -> T {
    let cu = dot(&C[i], u);
    (drho + rho * (cu * 3.0 + cu * cu * 4.5 - usq15)) * W[i]
}

/// Shifted equilibrium of all directions (see [`equilibrium_shifted_i`]).
#[inline(always)]
pub fn equilibrium_shifted<T: Num>(drho: T, u: [T; 3]) -> [T; Q] {
    let rho = drho + T::splat(1.0);
    let usq15 = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]) * 1.5;
    let mut feq = [T::splat(0.0); Q];
    for (i, v) in feq.iter_mut().enumerate() {
        *v = equilibrium_shifted_i(i, drho, rho, &u, usq15);
    }
    feq
}

/// Guo forcing term of direction i, S_i = (1 − ω/2) w_i [3 (c_i − u) + 9 (c_i·u) c_i] · F,
/// with ω = 1/τ and `uf` = u·F precomputed. Σ_i S_i = 0 and Σ_i c_i S_i = (1 − ω/2) F, so
/// with the half-force velocity the collision adds exactly F to the momentum.
#[inline(always)]
pub fn guo_source_i<T: Num>(i: usize, u: &[T; 3], force: &[T; 3], uf: T, omega: f64) -> T {
    let cu = dot(&C[i], u);
    let cf = dot(&C[i], force);
    ((cf - uf) * 3.0 + cu * cf * 9.0) * ((1.0 - 0.5 * omega) * W[i])
}

/// The collision's relaxation rates: ω⁺ for the part of the populations even in c (the
/// viscous stress; ν = (1/ω⁺ − ½)/3) and ω⁻ for the part odd in c (the momentum flux's
/// non-hydrodynamic moments). BGK is ω⁻ = ω⁺. The two-relaxation-time collision (TRT;
/// Ginzburg, Verhaeghe & d'Humières 2008, Commun. Comput. Phys. 3 427) fixes the "magic"
/// product Λ = (1/ω⁺ − ½)(1/ω⁻ − ½) instead: its steady solutions, boundary positions
/// included, then depend on τ only through ν, so a run at another τ and the same Re gives
/// the same steady flow. Λ = ¼ at τ = 1 is BGK at τ = 1 (ω⁻ = ω⁺ = 1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rates {
    /// ω⁺ = 1/τ.
    pub plus: f64,
    /// ω⁻ (= ω⁺ for BGK).
    pub minus: f64,
}

impl Rates {
    /// BGK with relaxation time τ.
    pub fn bgk(tau: f64) -> Self {
        Rates {
            plus: 1.0 / tau,
            minus: 1.0 / tau,
        }
    }

    /// TRT with relaxation time τ (ω⁺ = 1/τ) and magic parameter Λ > 0: τ⁻ = ½ + Λ/(τ − ½).
    pub fn trt(tau: f64, magic: f64) -> Self {
        Rates {
            plus: 1.0 / tau,
            minus: 1.0 / (0.5 + magic / (tau - 0.5)),
        }
    }

    /// Whether both parts relax at one rate (BGK: the single-rate arithmetic).
    pub fn is_bgk(&self) -> bool {
        self.plus == self.minus
    }

    /// Whether these rates fit a fluid of relaxation time `tau`: ω⁺ = 1/τ and 0 < ω⁻ < 2.
    pub fn check(&self, tau: f64) -> Result<(), String> {
        if self.plus != 1.0 / tau {
            return Err(format!(
                "collision rate ω⁺ = {} is not 1/τ = {} of this fluid",
                self.plus,
                1.0 / tau
            ));
        }
        if !(self.minus > 0.0 && self.minus < 2.0) {
            return Err(format!("collision rate ω⁻ = {} outside (0, 2)", self.minus));
        }
        Ok(())
    }
}

/// One collision with Guo forcing of a cell's shifted populations, in place. Where `rates`
/// are BGK's (ω⁻ = ω⁺ = ω), f_i ← f_i + ω (f_i^eq − f_i) + S_i, with u = (j + F/2)/ρ the
/// physical velocity (Guo et al. 2002); else the two-relaxation-time collision
///
///   f_i ← f_i − ω⁺ (f_i⁺ − e_i⁺) − ω⁻ (f_i⁻ − e_i⁻) + (1 − ω⁺/2) S_i⁺ + (1 − ω⁻/2) S_i⁻,
///
/// f_i^± = (f_i ± f_ī)/2 and e^±, S^± the parts of the equilibrium and of Guo's source even
/// and odd in c (Ginzburg et al. 2008; the forcing split as in Seta 2013, Phys. Rev. E 87
/// 063304). The momentum gains exactly F either way.
///
/// Evaluated per pair of opposite directions (i, ī): f^eq and S split into a part even in c_i
/// and a part odd in c_i, which halves the arithmetic; the result is the formula of
/// [`equilibrium_shifted_i`] and [`guo_source_i`] up to rounding.
#[inline(always)]
pub fn collide_guo<T: Num>(f: &mut [T; Q], force: [T; 3], rates: Rates) -> [T; 3] {
    // Two instances, so that BGK's arithmetic carries no trace of the second rate.
    if rates.is_bgk() {
        collide_paired::<T, true, false>(f, force, rates)
    } else {
        collide_paired::<T, true, true>(f, force, rates)
    }
}

/// [`collide_guo`] without a force.
#[inline(always)]
pub fn collide<T: Num>(f: &mut [T; Q], rates: Rates) {
    let zero = [T::splat(0.0); 3];
    let _ = if rates.is_bgk() {
        collide_paired::<T, false, false>(f, zero, rates)
    } else {
        collide_paired::<T, false, true>(f, zero, rates)
    };
}

#[allow(clippy::absurd_extreme_comparisons, clippy::out_of_bounds_indexing)]
#[inline(always)]
fn collide_paired<T: Num, const FORCED: bool, const TRT: bool>(
    f: &mut [T; Q],
    force: [T; 3],
    rates: Rates,
) -> [T; 3] {
    let (drho, j) = moments(f);
    let rho = drho + T::splat(1.0);
    let inv_rho = rho.recip();
    let u = if FORCED {
        [
            force[0].mul_add(T::splat(0.5), j[0]) * inv_rho,
            force[1].mul_add(T::splat(0.5), j[1]) * inv_rho,
            force[2].mul_add(T::splat(0.5), j[2]) * inv_rho,
        ]
    } else {
        [j[0] * inv_rho, j[1] * inv_rho, j[2] * inv_rho]
    };
    let usq15 = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]) * 1.5;
    // ω⁺ for the even parts, ω⁻ for the odd ones (the same number for BGK).
    let (omega, omega_odd) = (rates.plus, rates.minus);
    let keep = T::splat(1.0 - omega);
    let pre = 1.0 - 0.5 * omega;
    let pre_odd = 1.0 - 0.5 * omega_odd;
    let uf3 = if FORCED {
        (u[0] * force[0] + u[1] * force[1] + u[2] * force[2]) * 3.0
    } else {
        T::splat(0.0)
    };
    // With the per-weight constants
    //   K = ω w (δρ − ρ·3/2 u²) − 3 (1 − ω/2) w u·F,  B = 9/2 ω w ρ,  Cc = 3 ω w ρ,
    //   D = 9 (1 − ω/2) w,  G = 3 (1 − ω/2) w,
    // direction i and its opposite ī get
    //   f_i ← (1 − ω) f_i + even + odd,  f_ī ← (1 − ω) f_ī + even − odd,
    //   even = K + (c·u) (B c·u + D c·F),  odd = Cc c·u + G c·F,
    // which is ω f^eq + S of the textbook split into its parts even and odd in c. For TRT,
    // Cc and G take ω⁻, and the pair relaxes its even and odd parts separately:
    //   a = even − ω⁺/2 (f_i + f_ī),  b = odd − ω⁻/2 (f_i − f_ī),
    //   f_i ← f_i + (a + b),  f_ī ← f_ī + (a − b).
    let class = |wi: f64| {
        let ow = omega * wi;
        let base = (drho - rho * usq15) * ow;
        let k = if FORCED {
            base - uf3 * (pre * wi)
        } else {
            base
        };
        (k, rho * (4.5 * ow), rho * (3.0 * (omega_odd * wi)))
    };
    let (k1, b1, c1) = class(W[1]);
    let (k2, b2, c2) = class(W[7]);
    // Rest population: c = 0.
    {
        let (k0, _, _) = class(W[0]);
        f[0] = f[0].mul_add(keep, k0);
    }
    let half_plus = T::splat(-0.5 * omega);
    let half_minus = T::splat(-0.5 * omega_odd);
    for_each_q!(I, {
        if I % 2 == 1 {
            const J: usize = I + 1;
            let (k, b, cc) = if I < 7 { (k1, b1, c1) } else { (k2, b2, c2) };
            let cu = dot(&C[I], &u);
            let (even, odd) = if FORCED {
                let cf = dot(&C[I], &force);
                let t = b.mul_add(cu, cf * (9.0 * pre * W[I]));
                (
                    cu.mul_add(t, k),
                    cc.mul_add(cu, cf * (3.0 * pre_odd * W[I])),
                )
            } else {
                ((b * cu).mul_add(cu, k), cc * cu)
            };
            if !TRT {
                f[I] = f[I].mul_add(keep, even + odd);
                f[J] = f[J].mul_add(keep, even - odd);
            } else {
                let a = (f[I] + f[J]).mul_add(half_plus, even);
                let b = (f[I] - f[J]).mul_add(half_minus, odd);
                f[I] += a + b;
                f[J] += a - b;
            }
        }
    });
    u
}

/// Shifted populations of the fully developed simple shear u_x = γ̇ (z − z_mid): the
/// equilibrium plus the first-order Chapman–Enskog part f^neq_i = −3 τ w_i ρ γ̇ c_ix c_iz,
/// taken *after* collision (f* = f^eq + (1 − 1/τ) f^neq), the state the kernel stores.
pub fn couette_post_collision(ux: f64, shear_rate: f64, tau: f64) -> [f64; Q] {
    let mut f = equilibrium_shifted(0.0, [ux, 0.0, 0.0]);
    for i in 0..Q {
        let fneq = -3.0 * tau * W[i] * shear_rate * CF[i][0] * CF[i][2];
        f[i] += (1.0 - 1.0 / tau) * fneq;
    }
    f
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn velocity_set_is_symmetric_and_isotropic() {
        let wsum: f64 = W.iter().sum();
        assert!((wsum - 1.0).abs() < 1e-15);
        for i in 0..Q {
            for a in 0..3 {
                assert_eq!(C[OPP[i]][a], -C[i][a]);
            }
        }
        // Second- and fourth-order isotropy: Σ w c_a c_b = c_s² δ_ab, Σ w c_x⁴ = 3 c_s⁴, Σ w c_x² c_y² = c_s⁴.
        for a in 0..3 {
            for b in 0..3 {
                let m: f64 = (0..Q).map(|i| W[i] * CF[i][a] * CF[i][b]).sum();
                let expect = if a == b { CS2 } else { 0.0 };
                assert!((m - expect).abs() < 1e-15, "second moment {a}{b} = {m}");
            }
        }
        let m4: f64 = (0..Q).map(|i| W[i] * CF[i][0].powi(4)).sum();
        let m22: f64 = (0..Q)
            .map(|i| W[i] * CF[i][0].powi(2) * CF[i][1].powi(2))
            .sum();
        assert!((m4 - 3.0 * CS2 * CS2).abs() < 1e-15);
        assert!((m22 - CS2 * CS2).abs() < 1e-15);
    }

    #[test]
    fn equilibrium_has_the_right_moments() {
        let drho = 0.01;
        let u = [0.02, -0.01, 0.005];
        let feq = equilibrium_shifted(drho, u);
        let (d, j) = moments(&feq);
        assert!((d - drho).abs() < 1e-15);
        for a in 0..3 {
            assert!((j[a] - (1.0 + drho) * u[a]).abs() < 1e-15);
        }
    }

    #[test]
    fn paired_collision_equals_the_textbook_formula() {
        let mut f = equilibrium_shifted(0.003, [0.01, 0.02, -0.03]);
        f[7] += 1e-3;
        f[12] -= 4e-4;
        let force = [1e-4, -2e-4, 3e-5];
        let omega = 1.0 / 0.8;
        let (drho, j) = moments(&f);
        let rho = 1.0 + drho;
        let u: [f64; 3] = std::array::from_fn(|a| (j[a] + 0.5 * force[a]) / rho);
        let usq15 = 1.5 * (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]);
        let uf = u[0] * force[0] + u[1] * force[1] + u[2] * force[2];
        let expect: Vec<f64> = (0..Q)
            .map(|i| {
                f[i] + omega * (equilibrium_shifted_i(i, drho, rho, &u, usq15) - f[i])
                    + guo_source_i(i, &u, &force, uf, omega)
            })
            .collect();
        collide_guo(
            &mut f,
            force,
            Rates {
                plus: omega,
                minus: omega,
            },
        );
        for i in 0..Q {
            assert!(
                (f[i] - expect[i]).abs() < 1e-17,
                "direction {i}: {} vs {}",
                f[i],
                expect[i]
            );
        }
    }

    #[test]
    fn collision_conserves_mass_and_adds_the_force() {
        let mut f = equilibrium_shifted(0.003, [0.01, 0.02, -0.03]);
        f[7] += 1e-3;
        f[12] -= 4e-4;
        let (d0, j0) = moments(&f);
        let force = [1e-4, -2e-4, 3e-5];
        collide_guo(&mut f, force, Rates::bgk(0.8));
        let (d1, j1) = moments(&f);
        assert!((d1 - d0).abs() < 1e-16);
        for a in 0..3 {
            assert!((j1[a] - j0[a] - force[a]).abs() < 1e-16, "axis {a}");
        }
    }

    /// The textbook TRT collision with the forcing split by parity: each part of f, f^eq and
    /// Guo's S relaxes at its own rate (the formula of [`collide_guo`]).
    fn trt_textbook(f: &[f64; Q], force: [f64; 3], r: Rates) -> [f64; Q] {
        let (drho, j) = moments(f);
        let rho = 1.0 + drho;
        let u: [f64; 3] = std::array::from_fn(|a| (j[a] + 0.5 * force[a]) / rho);
        let usq15 = 1.5 * (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]);
        let uf = u[0] * force[0] + u[1] * force[1] + u[2] * force[2];
        let feq = |i: usize| equilibrium_shifted_i(i, drho, rho, &u, usq15);
        // Guo's source without its (1 − ω/2) factor (ω = 0 there).
        let s = |i: usize| guo_source_i(i, &u, &force, uf, 0.0);
        std::array::from_fn(|i| {
            let o = OPP[i];
            let (fp, fm) = (0.5 * (f[i] + f[o]), 0.5 * (f[i] - f[o]));
            let (ep, em) = (0.5 * (feq(i) + feq(o)), 0.5 * (feq(i) - feq(o)));
            let (sp, sm) = (0.5 * (s(i) + s(o)), 0.5 * (s(i) - s(o)));
            f[i] - r.plus * (fp - ep) - r.minus * (fm - em)
                + (1.0 - 0.5 * r.plus) * sp
                + (1.0 - 0.5 * r.minus) * sm
        })
    }

    fn perturbed_state() -> [f64; Q] {
        let mut f = equilibrium_shifted(0.003, [0.01, 0.02, -0.03]);
        f[7] += 1e-3;
        f[12] -= 4e-4;
        f[3] += 2e-4;
        f[16] -= 3e-4;
        f
    }

    #[test]
    fn trt_collision_equals_the_textbook_formula_and_keeps_the_conservation_laws() {
        let force = [1e-4, -2e-4, 3e-5];
        for (tau, magic) in [
            (0.8, 0.25),
            (0.6, 3.0 / 16.0),
            (1.3, 1.0 / 12.0),
            (1.0, 0.1),
        ] {
            let r = Rates::trt(tau, magic);
            assert!(!r.is_bgk());
            let lambda = (1.0 / r.plus - 0.5) * (1.0 / r.minus - 0.5);
            assert!((lambda - magic).abs() < 1e-15, "Λ {lambda} vs {magic}");
            let f0 = perturbed_state();
            let expect = trt_textbook(&f0, force, r);
            let mut f = f0;
            collide_guo(&mut f, force, r);
            for i in 0..Q {
                // Differences of O(1e-3) populations: a few ulps of the largest.
                assert!(
                    (f[i] - expect[i]).abs() < 2e-17,
                    "tau {tau} Λ {magic} direction {i}: {} vs {}",
                    f[i],
                    expect[i]
                );
            }
            let ((d0, j0), (d1, j1)) = (moments(&f0), moments(&f));
            assert!((d1 - d0).abs() < 1e-17, "mass");
            for a in 0..3 {
                assert!(
                    (j1[a] - j0[a] - force[a]).abs() < 1e-17,
                    "momentum axis {a}"
                );
            }
            // The force-free variant is the forced one at F = 0.
            let (mut a, mut b) = (f0, f0);
            collide(&mut a, r);
            collide_guo(&mut b, [0.0; 3], r);
            assert_eq!(a, b);
        }
    }

    #[test]
    fn trt_at_equal_rates_is_bgk_and_magic_quarter_at_tau_one_is_bgk_at_tau_one() {
        let force = [1e-4, -2e-4, 3e-5];
        // Λ = ¼ at τ = 1 gives ω⁻ = 1 exactly, so the single-rate path runs.
        assert!(Rates::trt(1.0, 0.25).is_bgk());
        let (mut a, mut b) = (perturbed_state(), perturbed_state());
        collide_guo(&mut a, force, Rates::trt(1.0, 0.25));
        collide_guo(&mut b, force, Rates::bgk(1.0));
        assert_eq!(a, b);
        // And the two-rate arithmetic with ω⁻ = ω⁺ agrees with BGK to round-off.
        let t = trt_textbook(&perturbed_state(), force, Rates::bgk(0.8));
        let mut c = perturbed_state();
        collide_guo(&mut c, force, Rates::bgk(0.8));
        for i in 0..Q {
            assert!((t[i] - c[i]).abs() < 2e-17, "direction {i}");
        }
    }
}
