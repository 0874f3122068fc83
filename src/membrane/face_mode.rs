//! The face-to-face mode of the viscous tension: a measure of how much the membrane's viscous
//! tension alternates between neighbouring faces, for the diagnosis of a failed run.
//!
//! **Why.** With membrane viscosity the runs that fail at Bq = 50 (one capsule at Ca = 1 with a
//! small self-mobility scale, dense suspensions at any Ca) fail the same way: a mode at the
//! scale of the faces, in which the viscous tension of each face differs from its neighbours'
//! in stripes and pentagons that follow the icosphere, grows by a constant factor per step
//! until the membrane crumples and the fluid density leaves its band (docs/validation.md §4
//! and §6). The density or Mach-number stop that ends such a run names the fluid, and its usual
//! advice (lower Re) makes this failure come sooner. This measure tells that failure apart.
//!
//! **What.** Per face f, the lab-frame viscous Cauchy tension τ_f (3×3, tangent to the face)
//! against the mean of its three edge neighbours, τ̄_f:
//!
//!   a = √(⟨|τ_f − τ̄_f|²⟩_f),   r = a / √(⟨|τ_f|²⟩_f),
//!
//! |·| the Frobenius norm, ⟨·⟩ the mean over the faces of every capsule. A smooth tension has
//! r of order (edge/R)² plus the mesh's irregularity; on the R = 5 icosphere in shear it stays
//! at 0.2–0.35 (measured on `examples/dense_small.toml` at Ca = 1, Bq = 50, until the mode
//! rises); an uncorrelated tension gives r = √(4/3) ≈ 1.15. In the failing dense run r grew
//! from 0.33 to 0.65 in the last 900 steps before the density stop, while a rose 100-fold.

/// The three faces that share an edge with each face of a closed, consistently oriented mesh
/// (every edge in exactly two faces, as [`super::Mesh::validate`] requires): entry k of face f
/// is the face across its edge (f_k, f_{k+1}).
pub fn edge_neighbours(faces: &[[u32; 3]]) -> Vec<[u32; 3]> {
    // Each directed edge (a, b) of face f is matched by the directed edge (b, a) of its
    // neighbour: sort the directed edges once and look the reversed ones up.
    let mut edges: Vec<((u32, u32), u32)> = faces
        .iter()
        .enumerate()
        .flat_map(|(f, t)| (0..3).map(move |k| ((t[k], t[(k + 1) % 3]), f as u32)))
        .collect();
    edges.sort_unstable();
    faces
        .iter()
        .map(|t| {
            std::array::from_fn(|k| {
                let rev = (t[(k + 1) % 3], t[k]);
                let i = edges
                    .binary_search_by(|e| e.0.cmp(&rev))
                    .expect("a closed mesh: every edge is shared by two faces");
                edges[i].1
            })
        })
        .collect()
}

/// Sums over faces for [`FaceMode`], to be added over capsules.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FaceMode {
    /// Σ_f |τ_f − τ̄_f|².
    pub alternation2: f64,
    /// Σ_f |τ_f|².
    pub tension2: f64,
}

impl FaceMode {
    /// Adds the faces of one capsule: `tension[f]` the viscous tension of face f as
    /// `[xx, yy, zz, xy, xz, yz]`, `neighbours` from [`edge_neighbours`] of its mesh.
    pub fn add(&mut self, tension: &[[f64; 6]], neighbours: &[[u32; 3]]) {
        assert_eq!(tension.len(), neighbours.len(), "one tension per face");
        // the off-diagonal entries count twice in the Frobenius norm
        const W: [f64; 6] = [1.0, 1.0, 1.0, 2.0, 2.0, 2.0];
        for (t, nb) in tension.iter().zip(neighbours) {
            for k in 0..6 {
                let mean = nb.iter().map(|&g| tension[g as usize][k]).sum::<f64>() / 3.0;
                self.alternation2 += W[k] * (t[k] - mean).powi(2);
                self.tension2 += W[k] * t[k] * t[k];
            }
        }
    }

    /// r = a / RMS tension; `None` without viscous tension.
    pub fn ratio(&self) -> Option<f64> {
        (self.tension2 > 0.0).then(|| (self.alternation2 / self.tension2).sqrt())
    }
}

/// r above which a failed run's viscous tension is read as dominated by the face mode: between
/// the 0.2–0.35 of a smooth tension on the R = 5 icosphere and the 0.63–0.68 of the failing
/// dense runs (module docs).
pub const FACE_MODE_RATIO: f64 = 0.5;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::membrane::Mesh;
    use rand::{RngExt, SeedableRng};

    fn centroid(m: &Mesh, f: &[u32; 3]) -> [f64; 3] {
        std::array::from_fn(|a| f.iter().map(|&v| m.vertices[v as usize][a]).sum::<f64>() / 3.0)
    }

    #[test]
    fn every_face_has_three_distinct_neighbours_sharing_its_edges() {
        let m = Mesh::icosphere(4, 1.0, [0.0; 3]).unwrap();
        let nb = edge_neighbours(&m.faces);
        for (f, n) in nb.iter().enumerate() {
            for k in 0..3 {
                let g = m.faces[n[k] as usize];
                let (a, b) = (m.faces[f][k], m.faces[f][(k + 1) % 3]);
                assert_ne!(n[k] as usize, f);
                assert!(g.contains(&a) && g.contains(&b), "face {f} edge {k}");
                // the relation is symmetric
                assert!(nb[n[k] as usize].contains(&(f as u32)));
            }
        }
    }

    /// A smooth tension (a fixed tensor times a linear function of position) gives r far below
    /// the threshold and shrinking under refinement; an uncorrelated one gives r ≈ √(4/3).
    #[test]
    fn a_smooth_tension_reads_low_and_an_alternating_one_high() {
        let mut last = f64::INFINITY;
        for n in [4, 8, 16] {
            let m = Mesh::icosphere(n, 5.0, [0.0; 3]).unwrap();
            let nb = edge_neighbours(&m.faces);
            let t: Vec<[f64; 6]> = m
                .faces
                .iter()
                .map(|f| {
                    let c = centroid(&m, f);
                    let s = 1.0 + 0.1 * c[0] - 0.05 * c[2];
                    [s, -0.5 * s, 0.2 * s, 0.3 * s, 0.0, -0.1 * s]
                })
                .collect();
            let mut fm = FaceMode::default();
            fm.add(&t, &nb);
            let r = fm.ratio().unwrap();
            assert!(r < 0.1 * FACE_MODE_RATIO, "mesh {n}: r = {r}");
            assert!(r < last, "mesh {n}: r = {r} not below {last}");
            last = r;
        }
        let m = Mesh::icosphere(8, 5.0, [0.0; 3]).unwrap();
        let nb = edge_neighbours(&m.faces);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let t: Vec<[f64; 6]> = (0..m.faces.len())
            .map(|_| {
                let s = if rng.random::<bool>() { 1.0 } else { -1.0 };
                [s, -0.5 * s, 0.2 * s, 0.3 * s, 0.0, -0.1 * s]
            })
            .collect();
        let mut fm = FaceMode::default();
        fm.add(&t, &nb);
        let r = fm.ratio().unwrap();
        assert!((r - (4.0f64 / 3.0).sqrt()).abs() < 0.05, "r = {r}");
        assert!(r > 2.0 * FACE_MODE_RATIO);
        assert_eq!(FaceMode::default().ratio(), None);
    }
}
