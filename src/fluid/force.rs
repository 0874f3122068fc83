//! The force-density field F(x) that the immersed boundary fills every step.
//!
//! Only rows (fixed y, z) marked active carry a force; the kernel runs its force-free variant on
//! the others and [`ForceField::clear`] zeroes only what was written, so a few capsules in a big
//! box cost little (OpenLB clears its whole field every step).

/// Force density per cell, the three components of a cell together (spreading a stencil row
/// touches one cache line, not three), with a per-row activity mask.
#[derive(Clone, Debug)]
pub struct ForceField {
    pub(crate) nx: usize,
    pub(crate) f: Vec<[f64; 3]>,
    pub(crate) active: Vec<bool>,
    /// Rows written since the last clear, and the same as a list in first-touch order.
    dirty: Vec<bool>,
    touched: Vec<usize>,
    uniform: Option<[f64; 3]>,
}

impl ForceField {
    pub fn new(nx: usize, ny: usize, nz: usize) -> Self {
        let n = nx * ny * nz;
        Self {
            nx,
            f: vec![[0.0; 3]; n],
            active: vec![false; ny * nz],
            dirty: vec![false; ny * nz],
            touched: Vec::new(),
            uniform: None,
        }
    }

    /// Adds `f` to the force density of cell `idx` (linear index x + nx (y + ny z)).
    #[inline]
    pub fn add(&mut self, idx: usize, f: [f64; 3]) {
        let row = idx / self.nx;
        if !self.dirty[row] {
            self.dirty[row] = true;
            self.active[row] = true;
            self.touched.push(row);
        }
        let c = &mut self.f[idx];
        c[0] += f[0];
        c[1] += f[1];
        c[2] += f[2];
    }

    /// Force density at a cell.
    #[inline]
    pub fn get(&self, idx: usize) -> [f64; 3] {
        self.f[idx]
    }

    /// Is any force present in row `row` (= y + ny z)?
    #[inline]
    pub fn row_active(&self, row: usize) -> bool {
        self.active[row]
    }

    /// Is any force present in rows `r0..r1`?
    #[inline]
    pub fn rows_active(&self, r0: usize, r1: usize) -> bool {
        self.active[r0..r1].iter().any(|&a| a)
    }

    /// A uniform body force g everywhere, kept across [`clear`](Self::clear) (e.g. the
    /// pressure gradient of a Poiseuille flow); `None` removes it.
    pub fn set_uniform(&mut self, g: Option<[f64; 3]>) {
        self.uniform = g;
        self.clear();
        if let Some(g) = g {
            self.f.fill(g);
            self.active.fill(true);
            self.touched.clear();
        }
    }

    /// Resets the field to the uniform part, touching only rows written since the last clear.
    pub fn clear(&mut self) {
        let g = self.uniform.unwrap_or([0.0; 3]);
        for &row in &self.touched {
            self.f[row * self.nx..(row + 1) * self.nx].fill(g);
            self.dirty[row] = false;
            self.active[row] = self.uniform.is_some();
        }
        self.touched.clear();
    }

    /// Runs `f` on consecutive slabs of `rows` rows (the last one shorter), in parallel: each
    /// slab owns its cells, so spreading can add to disjoint parts of the field at once. The
    /// slab boundaries depend only on `rows`, never on the thread count. `f` gets the slab's
    /// first row and the slab.
    pub fn par_slabs(&mut self, rows: usize, f: impl Fn(usize, &mut ForceSlab) + Sync) {
        use rayon::prelude::*;
        let nx = self.nx;
        let rows = rows.max(1);
        let touched: Vec<Vec<usize>> = self
            .f
            .par_chunks_mut(rows * nx)
            .zip(self.active.par_chunks_mut(rows))
            .zip(self.dirty.par_chunks_mut(rows))
            .enumerate()
            .map(|(k, ((f_, active), dirty))| {
                let mut slab = ForceSlab {
                    nx,
                    row0: k * rows,
                    f: f_,
                    active,
                    dirty,
                    touched: Vec::new(),
                };
                f(k * rows, &mut slab);
                slab.touched
            })
            .collect();
        for t in touched {
            self.touched.extend(t);
        }
    }

    /// Σ_x F(x), summed in a fixed order.
    pub fn total(&self) -> [f64; 3] {
        let mut t = [0.0; 3];
        for (row, &on) in self.active.iter().enumerate() {
            if on {
                for a in 0..3 {
                    t[a] += self.f[row * self.nx..(row + 1) * self.nx]
                        .iter()
                        .map(|c| c[a])
                        .sum::<f64>();
                }
            }
        }
        t
    }
}

/// A run of whole rows of a [`ForceField`], lent to one task by [`ForceField::par_slabs`].
pub struct ForceSlab<'a> {
    nx: usize,
    row0: usize,
    f: &'a mut [[f64; 3]],
    active: &'a mut [bool],
    dirty: &'a mut [bool],
    touched: Vec<usize>,
}

impl ForceSlab<'_> {
    /// Rows `row0..row0 + len` of the field.
    pub fn rows(&self) -> std::ops::Range<usize> {
        self.row0..self.row0 + self.active.len()
    }

    /// Adds `f` to cell x of row `row` (= y + ny z, one of this slab's rows).
    #[inline]
    pub fn add(&mut self, row: usize, x: usize, f: [f64; 3]) {
        let r = row - self.row0;
        if !self.dirty[r] {
            self.dirty[r] = true;
            self.active[r] = true;
            self.touched.push(row);
        }
        let c = &mut self.f[r * self.nx + x];
        c[0] += f[0];
        c[1] += f[1];
        c[2] += f[2];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clear_restores_the_uniform_part_only_where_written() {
        let mut f = ForceField::new(4, 3, 2);
        f.add(5, [1.0, 2.0, 3.0]);
        f.add(17, [1.0, 0.0, 0.0]);
        assert!(f.row_active(1) && f.row_active(4) && !f.row_active(0));
        assert_eq!(f.total(), [2.0, 2.0, 3.0]);
        f.clear();
        assert_eq!(f.total(), [0.0; 3]);
        assert!(f.active.iter().all(|a| !a));
        f.set_uniform(Some([1e-3, 0.0, 0.0]));
        f.add(0, [1.0, 0.0, 0.0]);
        f.clear();
        assert!((f.total()[0] - 24.0e-3).abs() < 1e-15);
        assert!(f.active.iter().all(|a| *a));
    }
}
