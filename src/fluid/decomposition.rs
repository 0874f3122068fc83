//! How the lattice is split between ranks: blocks of whole x-rows, b_y slabs along y times b_z
//! slabs along z ([`Blocks`]).
//!
//! Each rank holds rows y0 … y1 − 1 of planes z0 … z1 − 1, full length in x, so that every
//! lattice row (y, z), the unit of the canonical reductions ([`crate::fluid::stats`]), the
//! force field's row mask and the wall-exchange sums, lies on one rank: the split changes where
//! a number is computed, never how. That is why x is never split. A wall (z = 0 or z = Nz − 1)
//! lies on the ranks of the first or last z-slab. Slabs along one axis differ in thickness by
//! at most one row.

/// A split of `n` rows (or planes) into slabs.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Slabs {
    /// First row of each slab, and n at the end.
    starts: Vec<usize>,
}

/// Rows (or planes) a slab must hold at least: its halo comes from its two neighbours only.
pub const MIN_ROWS: usize = 2;

impl Slabs {
    /// Splits `n` rows along `axis` ("y" or "z") into `parts` slabs as even as they can be; an
    /// error, naming what is allowed, when a slab would be thinner than `min` (at least
    /// [`MIN_ROWS`]; more for the reach of an immersed-boundary kernel).
    pub fn new(n: usize, parts: usize, axis: &str, min: usize) -> Result<Self, String> {
        let min = min.max(MIN_ROWS);
        if parts == 0 {
            return Err("the number of ranks must be at least 1".into());
        }
        if parts > 1 && n < min * parts {
            return Err(format!(
                "domain.size: n{axis} = {n} cannot be split into {parts} slabs along {axis} (at \
                 least {min} per rank: use at most {} ranks along {axis}, or a larger n{axis})",
                n / min
            ));
        }
        Ok(Self {
            starts: (0..=parts).map(|r| n * r / parts).collect(),
        })
    }

    /// Number of slabs.
    pub fn parts(&self) -> usize {
        self.starts.len() - 1
    }

    /// The rows of slab `k`.
    pub fn rows(&self, k: usize) -> std::ops::Range<usize> {
        self.starts[k]..self.starts[k + 1]
    }

    /// The slab holding row y.
    pub fn owner(&self, y: usize) -> usize {
        self.starts.partition_point(|&s| s <= y) - 1
    }
}

/// The blocks of an nx × ny × nz lattice over `ranks` ranks: rank r = i_y + b_y i_z holds
/// y-slab i_y of [`Blocks::y`] and z-slab i_z of [`Blocks::z`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Blocks {
    pub y: Slabs,
    pub z: Slabs,
}

impl Blocks {
    /// The blocks `requested` ([b_x, b_y, b_z] with b_x = 1, from `domain.blocks`), or, when
    /// none is requested, the split with the fewest halo cells per rank among those that fit
    /// (ties go to fewer z-slabs, so that a cubic box on 2 or 4 ranks is cut in y-slabs).
    /// Every split slab holds at least `min` rows or planes (at least [`MIN_ROWS`]). An error
    /// names the field and what is allowed.
    pub fn new(
        size: [usize; 3],
        ranks: usize,
        requested: Option<[usize; 3]>,
        min: usize,
    ) -> Result<Self, String> {
        let [nx, ny, nz] = size;
        let min = min.max(MIN_ROWS);
        if ranks == 0 {
            return Err("the number of ranks must be at least 1".into());
        }
        if let Some([bx, by, bz]) = requested {
            if bx != 1 {
                return Err(format!(
                    "domain.blocks = [{bx}, {by}, {bz}]: x is never split (its rows are the unit \
                     of the canonical reductions), so the first entry must be 1"
                ));
            }
            if by * bz != ranks {
                return Err(format!(
                    "domain.blocks = [{bx}, {by}, {bz}] makes {} blocks, but the run has {ranks} \
                     ranks: the product must equal the number of ranks",
                    by * bz
                ));
            }
            return Ok(Self {
                y: Slabs::new(ny, by, "y", min)
                    .map_err(|e| format!("domain.blocks = [{bx}, {by}, {bz}]: {e}"))?,
                z: Slabs::new(nz, bz, "z", min)
                    .map_err(|e| format!("domain.blocks = [{bx}, {by}, {bz}]: {e}"))?,
            });
        }
        // Halo cells a rank exchanges per step: two rows of nx × nz/b_z when y is split, two
        // planes of nx × ny/b_y when z is.
        let cost = |by: usize, bz: usize| {
            let y = if by > 1 { 2 * nx * nz.div_ceil(bz) } else { 0 };
            let z = if bz > 1 { 2 * nx * ny.div_ceil(by) } else { 0 };
            y + z
        };
        let best = (1..=ranks)
            .filter(|bz| ranks.is_multiple_of(*bz))
            .map(|bz| (ranks / bz, bz))
            .filter(|&(by, bz)| (by == 1 || ny >= min * by) && (bz == 1 || nz >= min * bz))
            .min_by_key(|&(by, bz)| (cost(by, bz), bz));
        match best {
            Some((by, bz)) => Ok(Self {
                y: Slabs::new(ny, by, "y", min)?,
                z: Slabs::new(nz, bz, "z", min)?,
            }),
            None => Err(format!(
                "domain.size = [{nx}, {ny}, {nz}] cannot be split between {ranks} ranks (at least \
                 {min} rows and planes per block: use at most {} ranks)",
                (ny / min).max(1) * (nz / min).max(1)
            )),
        }
    }

    /// Number of ranks.
    pub fn ranks(&self) -> usize {
        self.y.parts() * self.z.parts()
    }

    /// The slab indices (i_y, i_z) of rank r.
    pub fn coords(&self, r: usize) -> (usize, usize) {
        (r % self.y.parts(), r / self.y.parts())
    }

    /// The rank of slab indices (i_y, i_z).
    pub fn rank_at(&self, iy: usize, iz: usize) -> usize {
        iy + self.y.parts() * iz
    }

    /// The rows and planes of rank r.
    pub fn block(&self, r: usize) -> [std::ops::Range<usize>; 2] {
        let (iy, iz) = self.coords(r);
        [self.y.rows(iy), self.z.rows(iz)]
    }

    /// The rank holding row y of plane z.
    pub fn owner(&self, y: usize, z: usize) -> usize {
        self.rank_at(self.y.owner(y), self.z.owner(z))
    }

    /// [b_x, b_y, b_z], as `domain.blocks` writes them.
    pub fn shape(&self) -> [usize; 3] {
        [1, self.y.parts(), self.z.parts()]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slabs_cover_every_row_once_and_evenly() {
        for (ny, ranks) in [(8, 1), (8, 3), (17, 4), (128, 7), (4, 2)] {
            let s = Slabs::new(ny, ranks, "y", 2).unwrap();
            assert_eq!(s.parts(), ranks);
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
        let e = Slabs::new(7, 4, "y", 2).unwrap_err();
        assert!(e.contains("at most 3 ranks along y"), "{e}");
        assert!(Slabs::new(8, 0, "y", 2).is_err());
        let e = Blocks::new([8, 8, 8], 4, Some([1, 1, 4]), 2).unwrap();
        assert_eq!(e.shape(), [1, 1, 4]);
        let e = Blocks::new([8, 8, 7], 4, Some([1, 1, 4]), 2).unwrap_err();
        assert!(
            e.contains("nz = 7") && e.contains("at most 3 ranks along z"),
            "{e}"
        );
    }

    #[test]
    fn blocks_cover_every_row_of_every_plane_once() {
        for (size, ranks, req) in [
            ([8, 8, 8], 4, Some([1, 2, 2])),
            ([5, 9, 7], 6, Some([1, 3, 2])),
            ([5, 9, 7], 6, None),
            ([4, 4, 12], 3, None),
        ] {
            let b = Blocks::new(size, ranks, req, 2).unwrap();
            assert_eq!(b.ranks(), ranks);
            let mut seen = vec![0; size[1] * size[2]];
            for r in 0..ranks {
                let [ys, zs] = b.block(r);
                assert_eq!(b.rank_at(b.coords(r).0, b.coords(r).1), r);
                for z in zs {
                    for y in ys.clone() {
                        assert_eq!(b.owner(y, z), r);
                        seen[y + size[1] * z] += 1;
                    }
                }
            }
            assert!(seen.iter().all(|&n| n == 1), "{size:?} on {ranks}");
        }
    }

    #[test]
    fn the_automatic_split_has_the_fewest_halo_cells() {
        // A cube on 2 and 4 ranks: y-slabs (a tie with 2 x 2 at 4, won by fewer z-slabs).
        assert_eq!(Blocks::new([64; 3], 2, None, 2).unwrap().shape(), [1, 2, 1]);
        assert_eq!(Blocks::new([64; 3], 4, None, 2).unwrap().shape(), [1, 4, 1]);
        // On 8 ranks 4 x 2 exchanges 2·64·32 + 2·64·16 cells against 2·64·64 for 8 x 1.
        assert_eq!(Blocks::new([64; 3], 8, None, 2).unwrap().shape(), [1, 4, 2]);
        // A flat box is cut across its short side: 2·64·8 cells per rank for y-slabs of
        // 64 × 64 × 8, 2·64·4 for z-slabs of 64 × 4 × 64.
        assert_eq!(
            Blocks::new([64, 64, 8], 4, None, 2).unwrap().shape(),
            [1, 4, 1]
        );
        assert_eq!(
            Blocks::new([64, 4, 64], 4, None, 2).unwrap().shape(),
            [1, 1, 4]
        );
        // 512³ on 4096 ranks: 64 x 64 blocks of 8 rows and 8 planes.
        assert_eq!(
            Blocks::new([512; 3], 4096, None, 2).unwrap().shape(),
            [1, 64, 64]
        );
        let e = Blocks::new([8, 4, 4], 9, None, 2).unwrap_err();
        assert!(e.contains("at most 4 ranks"), "{e}");
        // A kernel reaching 3 rows: 24³ fits 8 x 8 blocks but not 9 y-slabs.
        assert_eq!(Blocks::new([24; 3], 9, None, 3).unwrap().shape(), [1, 3, 3]);
        let e = Blocks::new([24; 3], 9, Some([1, 9, 1]), 3).unwrap_err();
        assert!(
            e.contains("domain.blocks = [1, 9, 1]") && e.contains("at most 8"),
            "{e}"
        );
        let e = Blocks::new([24; 3], 81, None, 3).unwrap_err();
        assert!(e.contains("use at most 64 ranks"), "{e}");
        let e = Blocks::new([8, 8, 8], 4, Some([2, 2, 1]), 2).unwrap_err();
        assert!(
            e.contains("domain.blocks") && e.contains("x is never split"),
            "{e}"
        );
        let e = Blocks::new([8, 8, 8], 4, Some([1, 2, 3]), 2).unwrap_err();
        assert!(e.contains("makes 6 blocks") && e.contains("4 ranks"), "{e}");
    }
}
