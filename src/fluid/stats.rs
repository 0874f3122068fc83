//! Whole-lattice observables (mass, momentum, speed and density extremes, the first non-finite
//! cell) in one canonical reduction order: one [`RowStats`] per lattice row (y, z), cells in x
//! order, then rows combined in global row order (y + ny z) by [`FieldStats::combine`].
//!
//! The order is fixed by the geometry alone, so the result does not depend on the thread count
//! (rows are scanned in parallel but combined in sequence) nor on how the lattice is split
//! between MPI ranks: a rank scans its own rows, the row records are gathered, and every rank
//! combines them in the same order as a serial run ([`crate::parallel`]). Bitwise equal
//! results across rank counts rest on this.

use crate::lattice::{self, Q};

/// What one lattice row (cells x = 0 … nx − 1 at fixed y, z) contributes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RowStats {
    /// Σ ρ over the row, in x order.
    pub mass: f64,
    /// Σ Σ_i c_i f*_i over the row (the stored, post-collision momentum), in x order.
    pub momentum: [f64; 3],
    /// Largest |u| and its x (∞ at the first non-finite cell, which then stays).
    pub speed: (f64, u32),
    pub rho_min: (f64, u32),
    pub rho_max: (f64, u32),
    /// The first cell whose density or velocity is not finite: (x, ρ, |u|).
    pub non_finite: Option<(u32, f64, f64)>,
    /// Σ (−1)^x j_x over the row, in x order: its share of the staggered mode along x
    /// ([`FieldStats::staggered`]).
    pub staggered_x: f64,
}

impl RowStats {
    /// Values per row in [`Self::to_f64s`].
    pub const LEN: usize = 14;

    /// An empty row (the identity of the scan).
    pub fn empty() -> Self {
        Self {
            mass: 0.0,
            momentum: [0.0; 3],
            speed: (0.0, 0),
            rho_min: (f64::INFINITY, 0),
            rho_max: (f64::NEG_INFINITY, 0),
            non_finite: None,
            staggered_x: 0.0,
        }
    }

    /// Scans a row given its cells' canonical shifted populations and force densities:
    /// `cell(x)` returns (f*, F) of cell x.
    pub fn scan(nx: usize, mut cell: impl FnMut(usize) -> ([f64; Q], [f64; 3])) -> Self {
        let mut s = Self::empty();
        for x in 0..nx {
            let (f, force) = cell(x);
            let (drho, j) = lattice::moments(&f);
            let rho = 1.0 + drho;
            s.mass += rho;
            for a in 0..3 {
                s.momentum[a] += j[a];
            }
            s.staggered_x += if x.is_multiple_of(2) { j[0] } else { -j[0] };
            let u = [
                (j[0] - 0.5 * force[0]) / rho,
                (j[1] - 0.5 * force[1]) / rho,
                (j[2] - 0.5 * force[2]) / rho,
            ];
            let speed = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
            let x = x as u32;
            if !(rho.is_finite() && speed.is_finite()) {
                if s.non_finite.is_none() {
                    s.non_finite = Some((x, rho, speed));
                    s.speed = (f64::INFINITY, x);
                }
                continue;
            }
            if speed > s.speed.0 {
                s.speed = (speed, x);
            }
            if rho < s.rho_min.0 {
                s.rho_min = (rho, x);
            }
            if rho > s.rho_max.0 {
                s.rho_max = (rho, x);
            }
        }
        s
    }

    /// The record as [`Self::LEN`] numbers, for the transport between ranks (exact: every x is
    /// below 2^32 and every value is carried bit for bit).
    pub fn to_f64s(&self, out: &mut Vec<f64>) {
        let (nf, nf_rho, nf_speed) = match self.non_finite {
            Some((x, r, s)) => (x as f64, r, s),
            None => (-1.0, 0.0, 0.0),
        };
        out.extend_from_slice(&[
            self.mass,
            self.momentum[0],
            self.momentum[1],
            self.momentum[2],
            self.speed.0,
            self.speed.1 as f64,
            self.rho_min.0,
            self.rho_min.1 as f64,
            self.rho_max.0,
            self.rho_max.1 as f64,
            nf,
            nf_rho,
            nf_speed,
            self.staggered_x,
        ]);
    }

    /// The inverse of [`Self::to_f64s`].
    pub fn from_f64s(v: &[f64]) -> Self {
        Self {
            mass: v[0],
            momentum: [v[1], v[2], v[3]],
            speed: (v[4], v[5] as u32),
            rho_min: (v[6], v[7] as u32),
            rho_max: (v[8], v[9] as u32),
            non_finite: (v[10] >= 0.0).then(|| (v[10] as u32, v[11], v[12])),
            staggered_x: v[13],
        }
    }
}

/// The observables of the whole lattice. Cells are dense indices x + nx (y + ny z).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FieldStats {
    pub mass: f64,
    pub momentum: [f64; 3],
    /// Largest |u| and its cell, the first in index order; ∞ at the first non-finite cell.
    pub max_speed: (f64, usize),
    pub rho_min: (f64, usize),
    pub rho_max: (f64, usize),
    /// The first non-finite cell in index order: (cell, ρ, |u|).
    pub non_finite: Option<(usize, f64, f64)>,
    /// The staggered momentum modes, Σ_cells (−1)^{x_a} j_a for a = x, y, z (the momentum
    /// along each axis alternating in sign from plane to plane along it, uniform across the
    /// other two). At the wave number π along a and 0 across, the lattice Boltzmann step leaves
    /// that mode's momentum unchanged up to its sign, whatever the collision (it conserves j,
    /// and streaming by c_a = ±1 flips the sign), so the viscosity does not damp it: a kernel
    /// without the even–odd condition (the two-point one) can feed it
    /// ([`crate::sim::stability`]).
    pub staggered: [f64; 3],
}

impl FieldStats {
    /// Combines row records given in global row order (row r = y + ny z covers cells
    /// nx r … nx r + nx − 1); ties go to the lower cell index.
    pub fn combine<'a>(nx: usize, ny: usize, rows: impl IntoIterator<Item = &'a RowStats>) -> Self {
        let mut out = Self {
            mass: 0.0,
            momentum: [0.0; 3],
            max_speed: (0.0, 0),
            rho_min: (f64::INFINITY, 0),
            rho_max: (f64::NEG_INFINITY, 0),
            non_finite: None,
            staggered: [0.0; 3],
        };
        let sign = |k: usize| if k.is_multiple_of(2) { 1.0 } else { -1.0 };
        for (r, s) in rows.into_iter().enumerate() {
            let cell = |x: u32| nx * r + x as usize;
            out.mass += s.mass;
            for a in 0..3 {
                out.momentum[a] += s.momentum[a];
            }
            out.staggered[0] += s.staggered_x;
            out.staggered[1] += sign(r % ny) * s.momentum[1];
            out.staggered[2] += sign(r / ny) * s.momentum[2];
            if s.speed.0 > out.max_speed.0 {
                out.max_speed = (s.speed.0, cell(s.speed.1));
            }
            if s.rho_min.0 < out.rho_min.0 {
                out.rho_min = (s.rho_min.0, cell(s.rho_min.1));
            }
            if s.rho_max.0 > out.rho_max.0 {
                out.rho_max = (s.rho_max.0, cell(s.rho_max.1));
            }
            if out.non_finite.is_none() {
                out.non_finite = s.non_finite.map(|(x, rho, u)| (cell(x), rho, u));
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn row_records_survive_the_transport_bit_for_bit_and_combine_in_index_order() {
        let mut rows = Vec::new();
        for r in 0..4u32 {
            rows.push(RowStats::scan(5, |x| {
                let mut f = [0.0; Q];
                f[1] = 0.01 * (x as f64 + r as f64);
                if r == 2 && x == 3 {
                    f[0] = f64::NAN;
                }
                (f, [0.0; 3])
            }));
        }
        let mut buf = Vec::new();
        for s in &rows {
            s.to_f64s(&mut buf);
        }
        assert_eq!(buf.len(), 4 * RowStats::LEN);
        let back: Vec<RowStats> = buf.chunks(RowStats::LEN).map(RowStats::from_f64s).collect();
        for (a, b) in rows.iter().zip(&back) {
            assert_eq!(a.mass.to_bits(), b.mass.to_bits());
            assert_eq!(a.speed.1, b.speed.1);
            assert_eq!(a.non_finite.map(|v| v.0), b.non_finite.map(|v| v.0));
        }
        let s = FieldStats::combine(5, 2, &back);
        // The NaN cell (row 2, x = 3) is the first non-finite one and holds the "largest" speed.
        assert_eq!(s.non_finite.map(|v| v.0), Some(2 * 5 + 3));
        assert_eq!(s.max_speed, (f64::INFINITY, 13));
        assert!(s.mass.is_nan());
        // Density extremes skip it: the largest ρ is in the last row, at x = 4.
        assert_eq!(s.rho_max.1, 3 * 5 + 4);
        assert_eq!(s.rho_min.1, 0);
    }
}
