//! How the lattice is split between ranks: slabs of whole rows along y.
//!
//! Each rank holds rows y0 … y1 − 1 of every z plane, full length in x, so that every lattice
//! row (y, z), the unit of the canonical reductions ([`crate::fluid::stats`]), the force
//! field's row mask and the wall-exchange sums, lies on one rank: the split changes where a
//! number is computed, never how. The walls (z = 0 and z = Nz − 1) therefore lie on every
//! rank. Slabs differ in thickness by at most one row.

/// The y-slabs of a lattice of `ny` rows over `ranks` ranks.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct YSlabs {
    /// First row of each rank, and ny at the end.
    starts: Vec<usize>,
}

/// Rows a slab must hold at least: its halo comes from its two neighbours only.
pub const MIN_ROWS: usize = 2;

impl YSlabs {
    /// Splits `ny` rows into `ranks` slabs as even as they can be; an error, naming what is
    /// allowed, when a slab would be thinner than [`MIN_ROWS`].
    pub fn new(ny: usize, ranks: usize) -> Result<Self, String> {
        if ranks == 0 {
            return Err("the number of ranks must be at least 1".into());
        }
        if ny < MIN_ROWS * ranks {
            return Err(format!(
                "domain.size: ny = {ny} rows cannot be split between {ranks} ranks (at least \
                 {MIN_ROWS} rows per rank: use at most {} ranks, or a larger ny)",
                ny / MIN_ROWS
            ));
        }
        Ok(Self {
            starts: (0..=ranks).map(|r| ny * r / ranks).collect(),
        })
    }

    /// Number of ranks.
    pub fn ranks(&self) -> usize {
        self.starts.len() - 1
    }

    /// The rows of rank `r`.
    pub fn rows(&self, r: usize) -> std::ops::Range<usize> {
        self.starts[r]..self.starts[r + 1]
    }

    /// The rank holding row y.
    pub fn owner(&self, y: usize) -> usize {
        self.starts.partition_point(|&s| s <= y) - 1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slabs_cover_every_row_once_and_evenly() {
        for (ny, ranks) in [(8, 1), (8, 3), (17, 4), (128, 7), (4, 2)] {
            let s = YSlabs::new(ny, ranks).unwrap();
            assert_eq!(s.ranks(), ranks);
            let mut next = 0;
            for r in 0..ranks {
                let rows = s.rows(r);
                assert_eq!(rows.start, next);
                assert!(rows.len() == ny / ranks || rows.len() == ny / ranks + 1);
                for y in rows.clone() {
                    assert_eq!(s.owner(y), r);
                }
                next = rows.end;
            }
            assert_eq!(next, ny);
        }
    }

    #[test]
    fn too_thin_a_slab_is_an_error_saying_what_fits() {
        let e = YSlabs::new(7, 4).unwrap_err();
        assert!(e.contains("at most 3 ranks"), "{e}");
        assert!(YSlabs::new(8, 0).is_err());
    }
}
