//! Reference (stress-free) geometry of a membrane, built from the mesh as given
//! (docs/design.md §3: the reference state is the mesh as built, V0 is the mesh's own volume, not
//! 4πR³/3, which would pre-stress it).
//!
//! For each triangle with reference corners X_0, X_1, X_2 a local orthonormal frame is chosen:
//! e_1 = (X_1 − X_0)/|X_1 − X_0|, n = (X_1 − X_0)×(X_2 − X_0)/|…|, e_2 = n × e_1. The corners get
//! 2D coordinates p_i = ((X_i − X_0)·e_1, (X_i − X_0)·e_2), and the linear shape functions N_i
//! (N_i(p_j) = δ_ij) have constant gradients ∇₀N_i: with E = [p_1 − p_0 | p_2 − p_0] (2×2),
//! ∇₀N_1 and ∇₀N_2 are the rows of E⁻¹ and ∇₀N_0 = −∇₀N_1 − ∇₀N_2 (Krüger 2012, thesis, §3.3;
//! Charrier et al. 1989). The deformation gradient of the face is then
//! F = Σ_i x_i ⊗ ∇₀N_i (3×2), which maps reference edge vectors to current ones.

use super::bending::{hinges, Hinge};
use super::mesh::{corners, volume_of};
use super::tensor::{cross, dot, norm3, scale3, sub3, Lanes, Lanes32, LANES, LANES32};
use serde::{Deserialize, Serialize};

/// Reference data of one triangle (`T = f64`), or of `LANES` triangles side by side
/// (`T = Lanes`, see [`FaceRef::gather`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FaceRef<T = f64> {
    /// Reference area A0.
    pub a0: T,
    /// Shape-function gradients ∇₀N_i, i = 0, 1, 2, in the face's own 2D frame.
    pub grad: [[T; 2]; 3],
}

impl FaceRef<Lanes> {
    /// The reference data of `LANES` consecutive faces, one per lane.
    #[inline(always)]
    pub fn gather(r: &[FaceRef; LANES]) -> Self {
        FaceRef {
            a0: Lanes::from_fn(|l| r[l].a0),
            grad: std::array::from_fn(|i| {
                std::array::from_fn(|k| Lanes::from_fn(|l| r[l].grad[i][k]))
            }),
        }
    }
}

impl FaceRef<Lanes32> {
    /// The reference data of `LANES32` consecutive faces, one per lane, rounded to f32 (the
    /// single-precision force pass).
    #[inline(always)]
    pub fn gather32(r: &[FaceRef; LANES32]) -> Self {
        FaceRef {
            a0: Lanes32::from_fn(|l| r[l].a0 as f32),
            grad: std::array::from_fn(|i| {
                std::array::from_fn(|k| Lanes32::from_fn(|l| r[l].grad[i][k] as f32))
            }),
        }
    }
}

/// Reference geometry of a whole membrane (shared by all capsules made from the same mesh).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Reference {
    /// Per-face reference data, in the mesh's face order.
    pub faces: Vec<FaceRef>,
    /// Reference volume V0 = the mesh's own enclosed volume.
    pub volume0: f64,
    /// Total reference area A0 = Σ_f A0_f.
    pub area0: f64,
    /// The hinges (interior edges with their opposite vertices) and their reference dihedral
    /// angles θ⁰, for the bending energy ([`super::bending`]).
    #[serde(default)]
    pub hinges: Vec<Hinge>,
    /// `faces` regrouped by `LANES` consecutive faces (full groups only), the layout the force
    /// loop reads; derived data, rebuilt by [`Reference::new`] and [`Reference::rebuild_lanes`].
    #[serde(skip)]
    pub lanes: Vec<FaceRef<Lanes>>,
    /// `faces` regrouped by `LANES32` consecutive faces (full groups only) in f32, the layout
    /// of the single-precision force pass; derived like `lanes`.
    #[serde(skip)]
    pub lanes32: Vec<FaceRef<Lanes32>>,
}

impl FaceRef {
    /// Reference data of the triangle with corners `x` (in the face's orientation order).
    /// A degenerate triangle gives non-finite gradients; validate meshes first.
    pub fn new(x: [[f64; 3]; 3]) -> Self {
        let d1 = sub3(x[1], x[0]);
        let d2 = sub3(x[2], x[0]);
        let nvec = cross(d1, d2);
        let a0 = 0.5 * norm3(nvec);
        let l1 = norm3(d1);
        let e1 = scale3(d1, 1.0 / l1);
        let n = scale3(nvec, 1.0 / norm3(nvec));
        let e2 = cross(n, e1);
        // E = [[l1, p2x], [0, p2y]] (columns are the edge vectors in the local frame)
        let p2x = dot(d2, e1);
        let p2y = dot(d2, e2);
        // E⁻¹ = 1/(l1 p2y) [[p2y, −p2x], [0, l1]]; rows = ∇N_1, ∇N_2
        let inv = 1.0 / (l1 * p2y);
        let g1 = [p2y * inv, -p2x * inv];
        let g2 = [0.0, l1 * inv];
        let g0 = [-g1[0] - g2[0], -g1[1] - g2[1]];
        FaceRef {
            a0,
            grad: [g0, g1, g2],
        }
    }
}

impl Reference {
    /// The reference data of lane block `b` (faces b·LANES …, the padding lanes of a last,
    /// partial block repeating its last face): the prebuilt [`Reference::lanes`] where the block
    /// is full and they are built, else gathered.
    #[inline(always)]
    pub fn lanes_of(&self, b: usize) -> FaceRef<Lanes> {
        let n = self.faces.len();
        if self.lanes.len() == n / LANES && b < n / LANES {
            self.lanes[b]
        } else {
            FaceRef::gather(&std::array::from_fn(|l| {
                self.faces[(b * LANES + l).min(n - 1)]
            }))
        }
    }

    /// Reference geometry of the surface with vertex positions `x` and triangles `faces`.
    /// Works for open patches too (then `volume0` is meaningless).
    pub fn new(x: &[[f64; 3]], faces: &[[u32; 3]]) -> Self {
        let faces_ref: Vec<FaceRef> = faces.iter().map(|f| FaceRef::new(corners(x, f))).collect();
        let area0 = faces_ref.iter().map(|f| f.a0).sum();
        let mut r = Reference {
            faces: faces_ref,
            volume0: volume_of(x, faces),
            area0,
            hinges: hinges(x, faces),
            lanes: Vec::new(),
            lanes32: Vec::new(),
        };
        r.rebuild_lanes();
        r
    }

    /// Rebuilds [`Reference::lanes`] and [`Reference::lanes32`] from [`Reference::faces`]
    /// (after deserialising).
    pub fn rebuild_lanes(&mut self) {
        self.lanes = self
            .faces
            .chunks_exact(LANES)
            .map(|c| FaceRef::gather(c.try_into().unwrap()))
            .collect();
        self.lanes32 = self
            .faces
            .chunks_exact(LANES32)
            .map(|c| FaceRef::gather32(c.try_into().unwrap()))
            .collect();
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;

    #[test]
    fn membrane_reference_gradients_reproduce_edges() {
        let x = [[0.3, -0.2, 1.0], [1.4, 0.1, 0.7], [0.2, 0.9, 1.5]];
        let r = FaceRef::new(x);
        // F = Σ x_i ⊗ ∇N_i maps the local edge vectors to the 3D edges; check F·(p_j − p_0)
        // via the property Σ_i x_i (∇N_i · (p_j − p_0)) = x_j − x_0, i.e. ∇N_i·E = δ.
        let f = |a: usize, k: usize| -> f64 { (0..3).map(|i| x[i][a] * r.grad[i][k]).sum() };
        // C = FᵀF must have det C·A0² = (area)² of the same triangle ⇒ det C = 1 at rest
        let mut c = [[0.0; 2]; 2];
        for k in 0..2 {
            for l in 0..2 {
                c[k][l] = (0..3).map(|a| f(a, k) * f(a, l)).sum();
            }
        }
        assert!((c[0][0] - 1.0).abs() < 1e-14 && (c[1][1] - 1.0).abs() < 1e-14);
        assert!(c[0][1].abs() < 1e-14);
        let area = 0.5 * norm3(cross(sub3(x[1], x[0]), sub3(x[2], x[0])));
        assert!((r.a0 - area).abs() < 1e-15);
        for k in 0..2 {
            assert!((r.grad[0][k] + r.grad[1][k] + r.grad[2][k]).abs() < 1e-14);
        }
    }
}
