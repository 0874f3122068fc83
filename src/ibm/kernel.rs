//! Discrete delta functions of the immersed-boundary method, Δ(x) = φ(x)φ(y)φ(z) (Peskin 2002;
//! Krüger et al. 2017, *The Lattice Boltzmann Method*, §11.2). Each 1D kernel is a partition of
//! unity on the integer lattice, Σ_j φ(x − j) = 1 for every x, and has Σ_j (x − j) φ(x − j) = 0,
//! so spreading conserves force and interpolation is exact for linear fields.

use crate::config::KernelKind;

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

    /// φ(r) of the kernel.
    pub fn phi(self, r: f64) -> f64 {
        let a = r.abs();
        match self {
            // φ₂(r) = 1 − |r| for |r| ≤ 1 (the paper's §2.1).
            KernelKind::TwoPoint => (1.0 - a).max(0.0),
            // Roma, Peskin & Berger (1999) 3-point kernel.
            KernelKind::Peskin3 => {
                if a <= 0.5 {
                    (1.0 + (1.0 - 3.0 * a * a).sqrt()) / 3.0
                } else if a <= 1.5 {
                    (5.0 - 3.0 * a - (-2.0 + 6.0 * a - 3.0 * a * a).max(0.0).sqrt()) / 6.0
                } else {
                    0.0
                }
            }
            // Peskin (2002) 4-point kernel.
            KernelKind::Peskin4 => {
                if a <= 1.0 {
                    (3.0 - 2.0 * a + (1.0 + 4.0 * a - 4.0 * a * a).sqrt()) / 8.0
                } else if a <= 2.0 {
                    (5.0 - 2.0 * a - (-7.0 + 12.0 * a - 4.0 * a * a).max(0.0).sqrt()) / 8.0
                } else {
                    0.0
                }
            }
        }
    }

    /// The first lattice index and the width of the stencil of a point at coordinate x
    /// (those of [`KernelKind::stencil`], without the weights).
    #[inline]
    pub fn span(self, x: f64) -> (i64, usize) {
        match self {
            KernelKind::TwoPoint => (x.floor() as i64, 2),
            KernelKind::Peskin3 => (x.round() as i64 - 1, 3),
            KernelKind::Peskin4 => (x.floor() as i64 - 1, 4),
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

#[cfg(test)]
mod tests {
    use super::*;

    const ALL: [KernelKind; 3] = KernelKind::ALL;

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
