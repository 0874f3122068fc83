//! Discrete delta functions of the immersed-boundary method, Δ(x) = φ(x)φ(y)φ(z) (Peskin 2002;
//! Krüger et al. 2017, *The Lattice Boltzmann Method*, §11.2). Each 1D kernel is a partition of
//! unity on the integer lattice, Σ_j φ(x − j) = 1 for every x, and has Σ_j (x − j) φ(x − j) = 0,
//! so spreading conserves force and interpolation is exact for linear fields.

use serde::{Deserialize, Serialize};

/// IB interpolation kernel: the two-point (linear) one, or Peskin's 3- and 4-point ones.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum KernelKind {
    #[default]
    TwoPoint,
    Peskin3,
    Peskin4,
}

/// Largest stencil width of any kernel (the 4-point one).
pub const MAX_WIDTH: usize = 4;

/// The lattice nodes j0, j0+1, … j0+width−1 that a point at coordinate `x` touches, and their
/// weights φ(x − j).
#[derive(Clone, Copy, Debug)]
pub struct Stencil1 {
    pub first: i64,
    pub width: usize,
    pub weights: [f64; MAX_WIDTH],
}

impl KernelKind {
    /// Every kernel, for loops over the choices.
    pub const ALL: [KernelKind; 3] = [
        KernelKind::TwoPoint,
        KernelKind::Peskin3,
        KernelKind::Peskin4,
    ];

    /// Nodes on each side of the point that the kernel can reach: ⌈support⌉.
    pub fn reach(self) -> f64 {
        match self {
            KernelKind::TwoPoint => 1.0,
            KernelKind::Peskin3 => 1.5,
            KernelKind::Peskin4 => 2.0,
        }
    }

    /// Lattice nodes per axis of a stencil.
    pub fn width(self) -> usize {
        match self {
            KernelKind::TwoPoint => 2,
            KernelKind::Peskin3 => 3,
            KernelKind::Peskin4 => 4,
        }
    }

    /// φ(r) of the kernel.
    pub fn phi(self, r: f64) -> f64 {
        match self {
            KernelKind::TwoPoint => TwoPoint::phi(r),
            KernelKind::Peskin3 => Peskin3::phi(r),
            KernelKind::Peskin4 => Peskin4::phi(r),
        }
    }

    /// The first lattice index and the width of the stencil of a point at coordinate x
    /// (those of [`KernelKind::stencil`], without the weights).
    #[inline]
    pub fn span(self, x: f64) -> (i64, usize) {
        match self {
            KernelKind::TwoPoint => (TwoPoint::first(x), 2),
            KernelKind::Peskin3 => (Peskin3::first(x), 3),
            KernelKind::Peskin4 => (Peskin4::first(x), 4),
        }
    }

    /// The kernel's self-weight at point p, Σ_x Δ(p − x)² = Π_axes Σ_k φ_k²: how much of a
    /// force spread from p comes back when the velocity is read at p with the same kernel
    /// (between 1/8 and 1 for the two-point kernel).
    pub fn self_weight(self, p: [f64; 3]) -> f64 {
        /// Π_axes Σ_k φ_k² with the kernel's stencil unrolled ([`Delta::stencil`]: the
        /// weights of [`KernelKind::stencil`] bit for bit, summed in the same order).
        #[inline(always)]
        fn of<K: Delta<W>, const W: usize>(p: [f64; 3]) -> f64 {
            p.iter()
                .map(|&x| K::stencil(x).1.iter().map(|w| w * w).sum::<f64>())
                .product()
        }
        match self {
            KernelKind::TwoPoint => of::<TwoPoint, 2>(p),
            KernelKind::Peskin3 => of::<Peskin3, 3>(p),
            KernelKind::Peskin4 => of::<Peskin4, 4>(p),
        }
    }

    /// The 1D stencil of a point at coordinate x.
    #[inline]
    pub fn stencil(self, x: f64) -> Stencil1 {
        let (first, width) = self.span(x);
        let mut weights = [0.0; MAX_WIDTH];
        for (k, w) in weights.iter_mut().enumerate().take(width) {
            *w = self.phi(x - (first + k as i64) as f64);
        }
        Stencil1 {
            first,
            width,
            weights,
        }
    }
}

/// One kernel as a type with its width W as a constant, for the hot loops of spreading and
/// interpolation: they dispatch once on [`KernelKind`] and the compiler unrolls the stencil.
/// The weights are those of [`KernelKind::stencil`], bit for bit.
pub trait Delta<const W: usize>: Send + Sync {
    /// The kernel's name among the choices.
    const KIND: KernelKind;
    /// The first lattice index of the stencil of a point at coordinate x.
    fn first(x: f64) -> i64;
    /// φ(r).
    fn phi(r: f64) -> f64;
    /// The first index and the W weights φ(x − j).
    #[inline(always)]
    fn stencil(x: f64) -> (i64, [f64; W]) {
        let first = Self::first(x);
        (
            first,
            std::array::from_fn(|k| Self::phi(x - (first + k as i64) as f64)),
        )
    }
}

/// φ₂(r) = 1 − |r| for |r| ≤ 1 (the paper's §2.1).
pub struct TwoPoint;
/// Roma, Peskin & Berger (1999) 3-point kernel.
pub struct Peskin3;
/// Peskin (2002) 4-point kernel.
pub struct Peskin4;

impl Delta<2> for TwoPoint {
    const KIND: KernelKind = KernelKind::TwoPoint;
    #[inline(always)]
    fn first(x: f64) -> i64 {
        x.floor() as i64
    }
    #[inline(always)]
    fn phi(r: f64) -> f64 {
        (1.0 - r.abs()).max(0.0)
    }
}

impl Delta<3> for Peskin3 {
    const KIND: KernelKind = KernelKind::Peskin3;
    #[inline(always)]
    fn first(x: f64) -> i64 {
        x.round() as i64 - 1
    }
    #[inline(always)]
    fn phi(r: f64) -> f64 {
        let a = r.abs();
        if a <= 0.5 {
            (1.0 + (1.0 - 3.0 * a * a).sqrt()) / 3.0
        } else if a <= 1.5 {
            (5.0 - 3.0 * a - (-2.0 + 6.0 * a - 3.0 * a * a).max(0.0).sqrt()) / 6.0
        } else {
            0.0
        }
    }
}

impl Delta<4> for Peskin4 {
    const KIND: KernelKind = KernelKind::Peskin4;
    #[inline(always)]
    fn first(x: f64) -> i64 {
        x.floor() as i64 - 1
    }
    #[inline(always)]
    fn phi(r: f64) -> f64 {
        let a = r.abs();
        if a <= 1.0 {
            (3.0 - 2.0 * a + (1.0 + 4.0 * a - 4.0 * a * a).sqrt()) / 8.0
        } else if a <= 2.0 {
            (5.0 - 2.0 * a - (-7.0 + 12.0 * a - 4.0 * a * a).max(0.0).sqrt()) / 8.0
        } else {
            0.0
        }
    }
}

/// Periodic wrap of lattice indices onto 0..n without an integer division on the hot path:
/// node coordinates stay unwrapped and may lie many box lengths away (capsules near a wall
/// travel far along x), so the remainder is needed for every node.
#[derive(Clone, Copy, Debug)]
pub struct Period {
    n: i64,
    inv: f64,
}

impl Period {
    pub fn new(n: usize) -> Self {
        assert!(n > 0, "a period must be positive");
        Self {
            n: n as i64,
            inv: 1.0 / n as f64,
        }
    }

    /// i mod n in 0..n (Euclidean), for |i| < 2⁵²: the quotient from the reciprocal is off
    /// by at most one, which the two corrections undo.
    #[inline(always)]
    pub fn wrap(self, i: i64) -> usize {
        if (0..self.n).contains(&i) {
            return i as usize;
        }
        let q = (i as f64 * self.inv).floor() as i64;
        let r = i - q * self.n;
        (if r < 0 {
            r + self.n
        } else if r >= self.n {
            r - self.n
        } else {
            r
        }) as usize
    }

    /// The wrapped indices first, first + 1, … first + W − 1.
    #[inline(always)]
    pub fn run<const W: usize>(self, first: i64) -> [usize; W] {
        let f = self.wrap(first);
        let n = self.n as usize;
        std::array::from_fn(|k| {
            let v = f + k;
            if v < n {
                v
            } else {
                v % n
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ALL: [KernelKind; 3] = KernelKind::ALL;

    /// The unrolled self-weight is bitwise Π_axes Σ_k φ_k² over [`KernelKind::stencil`]'s
    /// weights, at points off, on and half-way between lattice nodes, negative ones included.
    #[test]
    fn the_self_weight_is_bitwise_the_stencils_sum_of_squares() {
        for kind in ALL {
            for i in 0..500 {
                let t = i as f64;
                let p = [
                    -37.25 + 0.173 * t,
                    (0.5 * t).floor() + 0.5 * (i % 2) as f64,
                    5.0 + (1.7 * t).sin() * 20.0,
                ];
                let direct: f64 = p
                    .iter()
                    .map(|&x| {
                        let s = kind.stencil(x);
                        s.weights[..s.width].iter().map(|w| w * w).sum::<f64>()
                    })
                    .product();
                assert_eq!(
                    kind.self_weight(p).to_bits(),
                    direct.to_bits(),
                    "{kind:?} {p:?}"
                );
            }
        }
    }

    #[test]
    fn the_fast_wrap_is_the_euclidean_remainder() {
        for n in [1usize, 2, 3, 7, 128, 1000] {
            let p = Period::new(n);
            let big = [
                i64::from(i32::MAX) * 4096,
                -(1i64 << 51) + 3,
                (1i64 << 51) - 1,
            ];
            for i in (-5000i64..5000).chain(big) {
                assert_eq!(p.wrap(i), i.rem_euclid(n as i64) as usize, "{i} mod {n}");
            }
            let r: [usize; 4] = p.run(-1);
            for (k, v) in r.iter().enumerate() {
                assert_eq!(*v, (k as i64 - 1).rem_euclid(n as i64) as usize);
            }
        }
    }

    #[test]
    fn the_typed_kernels_give_the_weights_of_the_stencil() {
        fn check<K: Delta<W>, const W: usize>(k: KernelKind) {
            assert_eq!(k.width(), W);
            for n in 0..2000 {
                let x = -7.0 + n as f64 * 0.00731;
                let (first, w) = K::stencil(x);
                let s = k.stencil(x);
                assert_eq!((first, W), (s.first, s.width), "{k:?} at {x}");
                for j in 0..W {
                    assert_eq!(w[j].to_bits(), s.weights[j].to_bits(), "{k:?} at {x}");
                }
            }
        }
        check::<TwoPoint, 2>(KernelKind::TwoPoint);
        check::<Peskin3, 3>(KernelKind::Peskin3);
        check::<Peskin4, 4>(KernelKind::Peskin4);
    }

    #[test]
    fn kernels_are_partitions_of_unity_with_zero_first_moment() {
        for k in ALL {
            for n in 0..1000 {
                let x = -3.0 + n as f64 * 0.00731;
                let s = k.stencil(x);
                let sum: f64 = s.weights[..s.width].iter().sum();
                let first: f64 = (0..s.width)
                    .map(|j| (x - (s.first + j as i64) as f64) * s.weights[j])
                    .sum();
                assert!((sum - 1.0).abs() < 1e-14, "{k:?} at {x}: Σφ = {sum}");
                assert!(first.abs() < 1e-14, "{k:?} at {x}: Σ rφ = {first}");
                // Nothing outside the stencil carries weight.
                for j in [s.first - 1, s.first + s.width as i64] {
                    assert!(
                        k.phi(x - j as f64) < 1e-15,
                        "{k:?} at {x}: node {j} left out"
                    );
                }
            }
        }
    }
}
