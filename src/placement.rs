//! Where the capsules start: random sequential addition for dilute suspensions, an fcc
//! lattice for dense ones (docs/design.md §1; the paper's §3: surfaces at least one lattice spacing
//! apart, φ = 0.4 is 400 capsules of R = 8 in 128³). Periodic in x and y (minimum-image
//! distances), bounded by the walls in z.

use thiserror::Error;

/// What the placement has to respect.
#[derive(Clone, Copy, Debug)]
pub struct Region {
    /// Box lengths [Nx, Ny, Nz].
    pub size: [f64; 3],
    /// Capsule radius R.
    pub radius: f64,
    /// Minimum surface gap between capsules (the paper: 1 Δx).
    pub gap: f64,
    /// Allowed range of centre z, [lo, hi] (walls minus radius and kernel clearance), or None
    /// for a box periodic in z.
    pub z_range: Option<(f64, f64)>,
}

#[derive(Debug, Error, PartialEq)]
pub enum PlacementError {
    #[error(
        "cannot place {requested} capsules of (bounding) radius {radius:.3} with a surface gap of {gap} by {method}: at most {fits} fit \
         (φ ≤ {max_phi:.3}); lower suspension.volume_fraction/count{hint}"
    )]
    TooMany {
        requested: usize,
        fits: usize,
        max_phi: f64,
        radius: f64,
        gap: f64,
        method: &'static str,
        hint: &'static str,
    },
}

/// SplitMix64 (Steele, Lea & Flood 2014): ten lines, the same sequence on every platform and
/// crate version, so a seed always gives the same layout.
#[derive(Clone, Debug)]
pub struct SplitMix64(pub u64);

impl SplitMix64 {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

impl Region {
    fn z_bounds(&self) -> (f64, f64) {
        self.z_range.unwrap_or((0.0, self.size[2]))
    }

    fn periodic_z(&self) -> bool {
        self.z_range.is_none()
    }

    /// Minimum-image distance between two centres.
    pub fn distance(&self, a: &[f64; 3], b: &[f64; 3]) -> f64 {
        let mut s = 0.0;
        for k in 0..3 {
            let mut d = a[k] - b[k];
            if k < 2 || self.periodic_z() {
                d -= self.size[k] * (d / self.size[k]).round();
            }
            s += d * d;
        }
        s.sqrt()
    }

    /// Volume of one capsule, 4/3 π R³.
    pub fn capsule_volume(&self) -> f64 {
        4.0 / 3.0 * std::f64::consts::PI * self.radius.powi(3)
    }

    /// Number of capsules for a volume fraction: round(φ Nx Ny Nz / V).
    pub fn count_for(&self, phi: f64) -> usize {
        (phi * self.size.iter().product::<f64>() / self.capsule_volume()).round() as usize
    }

    fn phi_of(&self, n: usize) -> f64 {
        n as f64 * self.capsule_volume() / self.size.iter().product::<f64>()
    }
}

/// Random sequential addition of `n` centres (up to 20 000 tries per capsule).
pub fn random(region: &Region, n: usize, seed: u64) -> Result<Vec<[f64; 3]>, PlacementError> {
    let mut rng = SplitMix64(seed);
    let (zlo, zhi) = region.z_bounds();
    let min_d = 2.0 * region.radius + region.gap;
    let mut out: Vec<[f64; 3]> = Vec::with_capacity(n);
    for _ in 0..n {
        let mut placed = false;
        for _ in 0..20_000 {
            let c = [
                rng.next_f64() * region.size[0],
                rng.next_f64() * region.size[1],
                zlo + rng.next_f64() * (zhi - zlo),
            ];
            if out.iter().all(|o| region.distance(o, &c) >= min_d) {
                out.push(c);
                placed = true;
                break;
            }
        }
        if !placed {
            let fits = out.len();
            return Err(PlacementError::TooMany {
                requested: n,
                fits,
                max_phi: region.phi_of(fits),
                radius: region.radius,
                gap: region.gap,
                method: "random sequential addition",
                hint: ", or use packing = \"fcc\" for dense suspensions",
            });
        }
    }
    Ok(out)
}

/// Sites of a face-centred cubic lattice: a grid of spacings (sx, sy, sz) with the points whose
/// index sum is even. x and y use an even number of cells spanning the box (periodic), z as
/// many layers as fit between the bounds; the spacings are the largest that keep neighbours
/// 2R + gap apart. The `n` sites used are spread over the lattice by a seeded shuffle.
pub fn fcc(region: &Region, n: usize, seed: u64) -> Result<Vec<[f64; 3]>, PlacementError> {
    let d = 2.0 * region.radius + region.gap;
    let (zlo, zhi) = region.z_bounds();
    let mut best: Option<(usize, [usize; 3], [f64; 3])> = None;
    let max_m = |l: f64| ((2.0 * l / d).floor() as usize).max(2);
    for mx in (2..=max_m(region.size[0])).step_by(2) {
        for my in (2..=max_m(region.size[1])).step_by(2) {
            let (sx, sy) = (region.size[0] / mx as f64, region.size[1] / my as f64);
            // Neighbours: in-plane diagonal, axis second neighbours, out-of-plane diagonals.
            if sx * sx + sy * sy < d * d || 2.0 * sx < d || 2.0 * sy < d {
                continue;
            }
            let sz = (d * d - sx.min(sy).powi(2)).max(0.0).sqrt().max(d / 2.0);
            let layers = if region.periodic_z() {
                let m = ((region.size[2] / sz).floor() as usize) & !1;
                if m < 2 {
                    continue;
                }
                m
            } else {
                ((zhi - zlo) / sz).floor() as usize + 1
            };
            let sz = if region.periodic_z() {
                region.size[2] / layers as f64
            } else {
                sz
            };
            let cap = mx * my / 2 * layers;
            if best.is_none_or(|b| cap > b.0) {
                best = Some((cap, [mx, my, layers], [sx, sy, sz]));
            }
        }
    }
    let (cap, m, s) = best.unwrap_or((0, [0; 3], [0.0; 3]));
    if n > cap {
        return Err(PlacementError::TooMany {
            requested: n,
            fits: cap,
            max_phi: region.phi_of(cap),
            radius: region.radius,
            gap: region.gap,
            method: "an fcc lattice",
            hint: "",
        });
    }
    let mut sites = Vec::with_capacity(cap);
    for k in 0..m[2] {
        for j in 0..m[1] {
            for i in 0..m[0] {
                if (i + j + k) % 2 == 0 {
                    let z = if region.periodic_z() {
                        (k as f64 + 0.5) * s[2]
                    } else {
                        zlo + k as f64 * s[2]
                    };
                    sites.push([(i as f64 + 0.5) * s[0], (j as f64 + 0.5) * s[1], z]);
                }
            }
        }
    }
    // Fisher–Yates with the seeded generator: a uniform choice of which sites to fill.
    let mut rng = SplitMix64(seed);
    for i in (1..sites.len()).rev() {
        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
        sites.swap(i, j);
    }
    sites.truncate(n);
    Ok(sites)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_region() -> Region {
        // 128³ between walls, R = 8, gap 1, centres 2.5 (kernel reach + 1 + ½) plus R from the
        // wall planes at −½ and 127.5.
        Region {
            size: [128.0; 3],
            radius: 8.0,
            gap: 1.0,
            z_range: Some((10.0, 117.0)),
        }
    }

    fn check(region: &Region, c: &[[f64; 3]]) {
        let min_d = 2.0 * region.radius + region.gap;
        for (a, p) in c.iter().enumerate() {
            let (lo, hi) = region.z_bounds();
            assert!(
                p[2] >= lo - 1e-9 && p[2] <= hi + 1e-9,
                "capsule {a} at z = {} outside [{lo}, {hi}]",
                p[2]
            );
            for (b, q) in c.iter().enumerate().skip(a + 1) {
                let d = region.distance(p, q);
                assert!(
                    d >= min_d - 1e-9,
                    "capsules {a} and {b} are {d} apart (< {min_d})"
                );
            }
        }
    }

    #[test]
    fn the_papers_dense_suspension_packs_on_an_fcc_lattice() {
        let r = paper_region();
        // φ = 0.4 with V = 4/3 π R³ is 391 capsules; the paper's "400 capsules" is φ = 0.409.
        let n = r.count_for(0.4);
        assert_eq!(n, 391);
        assert!(
            (r.phi_of(n) - 0.4).abs() < r.phi_of(1),
            "φ reached to within one capsule"
        );
        let c = fcc(&r, 400, 7).unwrap();
        assert_eq!(c.len(), 400);
        check(&r, &c);
    }

    #[test]
    fn random_packing_respects_the_gap_and_is_reproducible() {
        let r = paper_region();
        let n = r.count_for(0.1);
        let a = random(&r, n, 42).unwrap();
        check(&r, &a);
        assert_eq!(a, random(&r, n, 42).unwrap());
        assert_ne!(a, random(&r, n, 43).unwrap());
        let f = fcc(&r, 50, 1).unwrap();
        assert_eq!(f, fcc(&r, 50, 1).unwrap());
    }

    #[test]
    fn an_impossible_request_says_what_fits() {
        let r = paper_region();
        let e = fcc(&r, 600, 1).unwrap_err();
        let PlacementError::TooMany { fits, max_phi, .. } = &e;
        assert!(*fits >= 400 && *fits < 600);
        assert!(e.to_string().contains("φ ≤"), "{e}");
        assert!((*max_phi - r.phi_of(*fits)).abs() < 1e-12);
        let small = Region {
            size: [20.0, 20.0, 20.0],
            radius: 5.0,
            gap: 1.0,
            z_range: Some((7.5, 11.5)),
        };
        let e = random(&small, 5, 1).unwrap_err();
        assert!(e.to_string().contains("fcc"), "{e}");
    }
}
