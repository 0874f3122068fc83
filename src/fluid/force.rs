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
    /// Rows still holding what was written before the last [`ForceField::clear_lazily`]: each
    /// is reset when first written again, or by [`ForceField::settle`].
    stale: Vec<bool>,
    stale_rows: Vec<usize>,
    uniform: Option<[f64; 3]>,
    /// How many times the field was cleared ([`ForceField::generation`]).
    generation: u64,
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
            stale: vec![false; ny * nz],
            stale_rows: Vec::new(),
            uniform: None,
            generation: 0,
        }
    }

    /// A count of the clears so far ([`Self::clear_lazily`], and so [`Self::clear`],
    /// [`Self::plan_rows`], [`Self::set_uniform`]): a solver that formed the active rows'
    /// cells elsewhere (on a device) knows from it whether the host's cells were rewritten
    /// since, or still wait for its copy.
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// Adds `f` to the force density of cell `idx` (linear index x + nx (y + ny z)).
    pub fn add(&mut self, idx: usize, f: [f64; 3]) {
        let nx = self.nx;
        let touched = {
            let mut all = self.as_slab();
            all.add(idx / nx, idx % nx, f);
            all.touched
        };
        self.touched.extend(touched);
    }

    /// The whole field as one slab.
    fn as_slab(&mut self) -> ForceSlab<'_> {
        ForceSlab {
            nx: self.nx,
            row0: 0,
            f: &mut self.f,
            active: &mut self.active,
            dirty: &mut self.dirty,
            stale: &mut self.stale,
            uniform: self.uniform.unwrap_or([0.0; 3]),
            touched: Vec::new(),
        }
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

    /// The force density of every cell, in index order (rows the kernel treats as inactive
    /// may hold stale values: read it together with [`Self::row_active`]).
    pub fn cells(&self) -> &[[f64; 3]] {
        &self.f
    }

    /// Is the field its uniform part alone, with no row written since the last clear (so an
    /// unchanged copy of it elsewhere needs no update)?
    pub fn is_uniform_only(&self) -> bool {
        self.touched.is_empty() && self.stale_rows.is_empty()
    }

    /// The uniform part ([`Self::set_uniform`]).
    pub fn uniform(&self) -> Option<[f64; 3]> {
        self.uniform
    }

    /// Clears the field (as [`Self::clear`]) and marks the rows for which `active(row)` holds
    /// as active and written, for a sweep that fills them completely
    /// ([`crate::fluid::Fluid::step_filling`]); their cells are left as they are until then.
    pub fn plan_rows(&mut self, active: impl Fn(usize) -> bool) {
        self.clear_lazily();
        for row in 0..self.active.len() {
            if active(row) {
                // rewritten whole by the sweep: not reset first
                self.stale[row] = false;
                if !self.dirty[row] {
                    self.dirty[row] = true;
                    self.touched.push(row);
                }
                self.active[row] = true;
            }
        }
        self.settle();
    }

    /// Sets the cells of every active row to the uniform part and lets `src` add the rest, in
    /// parallel over rows: what [`crate::fluid::Fluid::step_filling`] does inside its sweep,
    /// for a solver that fills the field before its step.
    pub fn fill_active_rows(&mut self, ny: usize, src: &dyn RowForces) {
        use rayon::prelude::*;
        let (nx, g) = (self.nx, self.uniform.unwrap_or([0.0; 3]));
        let active = &self.active;
        self.f
            .par_chunks_mut(nx)
            .enumerate()
            .filter(|(row, _)| active[*row])
            .for_each(|(row, cells)| {
                cells.fill(g);
                src.add_row(row % ny, row / ny, cells);
            });
    }

    /// Resets the field to the uniform part, touching only rows written since the last clear.
    pub fn clear(&mut self) {
        self.clear_lazily();
        self.settle();
    }

    /// [`ForceField::clear`], deferred: the rows written since the last clear read as reset
    /// (inactive) at once, but their cells are reset only when a row is first written again
    /// (it is then about to be in cache anyway), or by [`ForceField::settle`]. Spreading does
    /// this: a dense suspension writes almost every row every step, and a separate reset pass
    /// streamed the whole field through memory once more. Call `settle` before the cells are
    /// read.
    pub fn clear_lazily(&mut self) {
        self.generation += 1;
        let on = self.uniform.is_some();
        for &row in &self.touched {
            self.dirty[row] = false;
            self.active[row] = on;
            if !self.stale[row] {
                self.stale[row] = true;
                self.stale_rows.push(row);
            }
        }
        self.touched.clear();
    }

    /// Resets the rows that [`ForceField::clear_lazily`] left and nothing wrote since.
    pub fn settle(&mut self) {
        let g = self.uniform.unwrap_or([0.0; 3]);
        for &row in &self.stale_rows {
            if self.stale[row] {
                self.stale[row] = false;
                self.f[row * self.nx..(row + 1) * self.nx].fill(g);
            }
        }
        self.stale_rows.clear();
    }

    /// Runs `f` on consecutive slabs of `rows` rows (the last one shorter), in parallel: each
    /// slab owns its cells, so spreading can add to disjoint parts of the field at once. The
    /// slab boundaries depend only on `rows`, never on the thread count. `f` gets the slab's
    /// first row and the slab.
    pub fn par_slabs(&mut self, rows: usize, f: impl Fn(usize, &mut ForceSlab) + Sync) {
        use rayon::prelude::*;
        let nx = self.nx;
        let rows = rows.max(1);
        let self_uniform = self.uniform.unwrap_or([0.0; 3]);
        let touched: Vec<Vec<usize>> = self
            .f
            .par_chunks_mut(rows * nx)
            .zip(self.active.par_chunks_mut(rows))
            .zip(self.dirty.par_chunks_mut(rows))
            .zip(self.stale.par_chunks_mut(rows))
            .enumerate()
            .map(|(k, (((f_, active), dirty), stale))| {
                let mut slab = ForceSlab {
                    nx,
                    row0: k * rows,
                    f: f_,
                    active,
                    dirty,
                    stale,
                    uniform: self_uniform,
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

/// What fills the force rows inside the fluid's sweep ([`crate::fluid::Fluid::step_filling`]):
/// the spreading of the immersed boundary, carried out row by row where the collision needs
/// it ([`crate::ibm::FusedSpread`]).
pub trait RowForces: Sync {
    /// Adds the force density of lattice row y of plane z to `cells` (its nx cells, which
    /// hold the uniform part).
    fn add_row(&self, y: usize, z: usize, cells: &mut [[f64; 3]]);
    /// The node stencils behind the rows, for a solver that gathers the rows elsewhere (on a
    /// device: the `gpu` module) with the same sums; `None` where there are none.
    fn records(&self) -> Option<SpreadRecords<'_>> {
        None
    }
}

/// The stencils of a step's nodes as [`crate::ibm::FusedSpread`] holds them: bucketed by the
/// lattice row y + ny z where each stencil starts, one record of 3 W + 4 values per node
/// (first x cell, the W weights along x, y and z, the force), so that a row's force and a
/// node's interpolated velocity can be formed from them alone, sum for sum as on the CPU.
#[derive(Clone, Copy, Debug)]
pub struct SpreadRecords<'a> {
    /// Stencil width W.
    pub width: usize,
    /// The records, bucket after bucket.
    pub stencils: &'a [f64],
    /// Bucket r holds the records `start[r]..start[r + 1]` (one more entry than rows).
    pub start: &'a [usize],
    /// The node of each record.
    pub order: &'a [u32],
    /// Whether z is periodic (else the walls cut the stencils' start planes).
    pub periodic_z: bool,
}

/// Asks the cache for the lines of cells `at` and `at + 1` of a field of 3-vectors (the bytes 0
/// and 40 from the start of cell `at`: every pair of 24-byte cells lies in the lines of those
/// two bytes); nothing beyond the end. Spreading and interpolation call it for the nodes
/// ahead, whose stencil cells are scattered over a field no cache holds.
#[inline(always)]
pub fn prefetch_cells(cells: &[[f64; 3]], at: usize) {
    #[cfg(target_arch = "x86_64")]
    if let Some(c) = cells.get(at) {
        let p = c.as_ptr().cast::<i8>();
        // SAFETY: a prefetch never faults, and byte 40 lies in cell at + 1 when it is there.
        unsafe {
            std::arch::x86_64::_mm_prefetch(p, std::arch::x86_64::_MM_HINT_T0);
            if at + 1 < cells.len() {
                std::arch::x86_64::_mm_prefetch(p.add(40), std::arch::x86_64::_MM_HINT_T0);
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (cells, at);
}

/// A run of whole rows of a [`ForceField`], lent to one task by [`ForceField::par_slabs`].
pub struct ForceSlab<'a> {
    nx: usize,
    row0: usize,
    f: &'a mut [[f64; 3]],
    active: &'a mut [bool],
    dirty: &'a mut [bool],
    stale: &'a mut [bool],
    uniform: [f64; 3],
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
        let c = &mut self.row_mut(row)[x];
        c[0] += f[0];
        c[1] += f[1];
        c[2] += f[2];
    }

    /// Asks the cache for cell x of row `row` (if it is one of this slab's) and its
    /// neighbour ([`prefetch_cells`]).
    #[inline(always)]
    pub fn prefetch(&self, row: usize, x: usize) {
        if let Some(r) = row
            .checked_sub(self.row0)
            .filter(|&r| r < self.active.len())
        {
            prefetch_cells(self.f, r * self.nx + x);
        }
    }

    /// The cells of row `row` (one of this slab's rows), marked as written and active.
    #[inline]
    pub fn row_mut(&mut self, row: usize) -> &mut [[f64; 3]] {
        let r = row - self.row0;
        let cells = &mut self.f[r * self.nx..(r + 1) * self.nx];
        if !self.dirty[r] {
            if self.stale[r] {
                self.stale[r] = false;
                cells.fill(self.uniform);
            }
            self.dirty[r] = true;
            self.active[r] = true;
            self.touched.push(row);
        }
        cells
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
        // A lazy clear: rows read as reset at once, their cells once written again or settled.
        f.add(5, [1.0, 2.0, 3.0]);
        f.add(17, [1.0, 0.0, 0.0]);
        f.clear_lazily();
        assert!(f.active.iter().all(|a| !a));
        f.add(6, [0.5, 0.0, 0.0]);
        assert_eq!(
            f.get(5),
            [0.0; 3],
            "a stale row is reset when first written"
        );
        assert_eq!(f.get(6), [0.5, 0.0, 0.0]);
        f.par_slabs(2, |_, slab| {
            if slab.rows().contains(&4) {
                slab.add(4, 0, [0.25, 0.0, 0.0]);
            }
        });
        assert_eq!(f.get(17), [0.0; 3], "the same through a slab");
        assert_eq!(f.get(16), [0.25, 0.0, 0.0]);
        f.settle();
        assert_eq!(f.total(), [0.75, 0.0, 0.0]);
        f.clear();
        f.set_uniform(Some([1e-3, 0.0, 0.0]));
        f.add(0, [1.0, 0.0, 0.0]);
        f.clear();
        assert!((f.total()[0] - 24.0e-3).abs() < 1e-15);
        assert!(f.active.iter().all(|a| *a));
    }
}
