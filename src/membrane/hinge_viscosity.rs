//! Viscous resistance to the rate of bending at the node scale: a Maxwell branch on the
//! dihedral angles whose dashpot vanishes like the square of the mesh size.
//!
//! **Why.** The in-plane membrane viscosity resists the in-plane rate of strain only. An
//! out-of-plane corrugation of the nodes changes the face areas at second order in its
//! amplitude, so nothing in the membrane resists it at first order; the two-point kernel hardly
//! passes a node-scale pattern to the fluid, so the fluid does not either. Where the viscous
//! tension is compressive (squeezed capsules in a dense suspension, the compression phase of a
//! tank-treading capsule at Bq = 50) such a corrugation grows (docs/validation.md §6, "What the
//! face mode is not"): an elastic bending modulus that would cut off a physical wrinkle does not
//! stop it, because the viscous tension it has to hold is Bq Ca k_S, fifty times the elastic one.
//!
//! **What.** Each hinge e (an interior edge and its two faces, [`super::bending`]) carries a
//! viscous moment q_e that answers the rate of its dihedral angle θ_e with the dashpot
//!
//! ```text
//! η_e = 2√3 c μ_m ℓ_e²,        ℓ_e the edge's length in the reference shape,
//! ```
//!
//! the dihedral form (k_b = 2√3 κ, [`super::bending`]) of a bending viscosity ν_b = c μ_m ℓ²,
//! in series with a spring of the in-plane branch's relaxation time t_M (the same standard
//! linear solid, so that the branch shares the in-plane Maxwell step):
//!
//! ```text
//! q_e ← a q_e + G w_e (θ_e − θ_e^prev),   w_e = η_e / μ_m,  a = e^{−Δt/t_M},  G = (1 − a) μ_m/Δt,
//! F_i = −Σ_e q_e ∂θ_e/∂x_i.
//! ```
//!
//! Under refinement it vanishes: for a shape mode of wavenumber k the bending viscosity's
//! stress stands to the in-plane viscous stress as c (ℓ k)², so for the capsule's own shape
//! (k ≈ 1/R) it is c (ℓ/R)² (0.56 % at c = 0.25 on the quick capsule, ℓ/R = 0.15) and falls
//! like ℓ², while at the node scale (ℓ k ≈ π) it is of the order of the membrane viscosity
//! itself. The forces sum to zero and carry no torque (θ_e is invariant under rigid motions),
//! so the branch adds nothing to a capsule's total force.
//!
//! **Implicitly.** The semi-implicit move ([`super::self_mobility`]) takes this branch's stiff
//! part with the in-plane one: its tangent at unit modulus is Σ_e w_e ∇θ_e ∇θ_eᵀ (symmetric,
//! positive semi-definite, the rigid motions in its null space), added to K.

use super::bending::{dihedral, dihedral_and_gradient as angle_and_gradient, Hinge};
use super::tensor::{dot, sub3};

/// The dashpot weight of every hinge per unit c: w_e / c = 2√3 ℓ_e² (module docs), from the
/// reference positions `x0`.
pub fn unit_weights(x0: &[[f64; 3]], hinges: &[Hinge]) -> Vec<f64> {
    let k = 2.0 * 3f64.sqrt();
    hinges
        .iter()
        .map(|h| {
            let e = sub3(x0[h.v[1] as usize], x0[h.v[0] as usize]);
            k * dot(e, e)
        })
        .collect()
}

#[inline]
fn corners(x: &[[f64; 3]], v: &[u32; 4]) -> [[f64; 3]; 4] {
    v.map(|i| x[i as usize])
}

/// The per-hinge state: the viscous moment q_e and the angle θ_e^prev of the last step.
pub type HingeState = [f64; 2];

/// A fresh state at positions `x`: no moment, θ^prev the current angle.
pub fn at_rest(hinges: &[Hinge], x: &[[f64; 3]]) -> Vec<HingeState> {
    hinges
        .iter()
        .map(|h| [0.0, dihedral(&corners(x, &h.v))])
        .collect()
}

/// Advances the moments of one capsule by one step (gain G, decay a, weights c × `w`, `w` the
/// [`unit_weights`]) at positions `x` and adds the branch's forces to `forces`.
#[allow(clippy::too_many_arguments)]
pub fn step_forces(
    gain: f64,
    decay: f64,
    hinges: &[Hinge],
    w: &[f64],
    c: f64,
    x: &[[f64; 3]],
    state: &mut [HingeState],
    forces: &mut [[f64; 3]],
) {
    for ((h, &we), s) in hinges.iter().zip(w).zip(state.iter_mut()) {
        let (theta, g) = angle_and_gradient(&corners(x, &h.v));
        // the angle difference taken on the circle, so a hinge that folds through ±π does not
        // jump by 2π
        let mut d = theta - s[1];
        if d > std::f64::consts::PI {
            d -= 2.0 * std::f64::consts::PI;
        } else if d < -std::f64::consts::PI {
            d += 2.0 * std::f64::consts::PI;
        }
        s[0] = decay * s[0] + gain * c * we * d;
        s[1] = theta;
        for (k, &v) in h.v.iter().enumerate() {
            let o = &mut forces[v as usize];
            for i in 0..3 {
                o[i] -= s[0] * g[k][i];
            }
        }
    }
}

/// One hinge's gradient and weight, frozen for a solve.
#[derive(Clone, Copy, Debug, Default)]
pub struct FrozenHinge {
    g: [[f64; 3]; 4],
    w: f64,
}

/// Freezes the gradients of every hinge at positions `x`, with weights c × `w`.
pub fn freeze(hinges: &[Hinge], w: &[f64], c: f64, x: &[[f64; 3]], out: &mut Vec<FrozenHinge>) {
    out.clear();
    out.extend(hinges.iter().zip(w).map(|(h, &we)| FrozenHinge {
        g: angle_and_gradient(&corners(x, &h.v)).1,
        w: c * we,
    }));
}

/// out += K_h v = Σ_e w_e (∇θ_e · v) ∇θ_e.
pub fn tangent_add(hinges: &[Hinge], frozen: &[FrozenHinge], v: &[[f64; 3]], out: &mut [[f64; 3]]) {
    for (h, f) in hinges.iter().zip(frozen) {
        let mut s = 0.0;
        for (k, &i) in h.v.iter().enumerate() {
            s += dot(f.g[k], v[i as usize]);
        }
        s *= f.w;
        for (k, &i) in h.v.iter().enumerate() {
            for (o, g) in out[i as usize].iter_mut().zip(f.g[k]) {
                *o += s * g;
            }
        }
    }
}

/// `blocks[i]` += Σ_e∋i w_e ∇_iθ_e ⊗ ∇_iθ_e, the node's own 3×3 block of K_h.
pub fn diagonal_add(hinges: &[Hinge], frozen: &[FrozenHinge], blocks: &mut [[[f64; 3]; 3]]) {
    for (h, f) in hinges.iter().zip(frozen) {
        for (k, &i) in h.v.iter().enumerate() {
            let g = f.g[k];
            let b = &mut blocks[i as usize];
            for r in 0..3 {
                for c in 0..3 {
                    b[r][c] += f.w * g[r] * g[c];
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::membrane::reference::Reference;
    use crate::membrane::tensor::cross;
    use crate::membrane::Mesh;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn noisy(m: &Mesh, amp: f64, seed: u64) -> Vec<[f64; 3]> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        m.vertices
            .iter()
            .map(|p| {
                let q = [1.2 * p[0] + 0.3 * p[2], 0.9 * p[1], 1.05 * p[2]];
                q.map(|v| v + amp * (rng.random::<f64>() - 0.5))
            })
            .collect()
    }

    fn random_field(n: usize, seed: u64) -> Vec<[f64; 3]> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| std::array::from_fn(|_| rng.random::<f64>() - 0.5))
            .collect()
    }

    fn quad(hinges: &[Hinge], fr: &[FrozenHinge], v: &[[f64; 3]]) -> f64 {
        let mut kv = vec![[0.0; 3]; v.len()];
        tangent_add(hinges, fr, v, &mut kv);
        kv.iter().zip(v).map(|(a, b)| dot(*a, *b)).sum()
    }

    /// The gradient against central differences of the angle (ε = 10⁻⁶, agreement to 10⁻⁶
    /// of the largest component: the O(ε²) truncation and the round-off of angles ~0.3).
    #[test]
    fn hinge_viscosity_gradient_matches_finite_differences() {
        let m = Mesh::icosphere(3, 4.0, [0.0; 3]).unwrap();
        let r = Reference::new(&m.vertices, &m.faces);
        let x = noisy(&m, 0.3, 3);
        let eps = 1e-6;
        let mut worst: f64 = 0.0;
        for h in r.hinges.iter().step_by(7) {
            let p = corners(&x, &h.v);
            let (_, g) = angle_and_gradient(&p);
            let gmax = g.iter().flatten().fold(0.0f64, |a, v| a.max(v.abs()));
            for k in 0..4 {
                for i in 0..3 {
                    let (mut pp, mut pm) = (p, p);
                    pp[k][i] += eps;
                    pm[k][i] -= eps;
                    let fd = (dihedral(&pp) - dihedral(&pm)) / (2.0 * eps);
                    worst = worst.max((fd - g[k][i]).abs() / gmax);
                }
            }
        }
        assert!(worst < 1e-6, "worst relative error {worst}");
    }

    /// The forces of one step are minus the derivative of the dissipation-like potential
    /// ½ Σ G w_e (θ_e − θ_e^prev)² from a fresh state, sum to zero and carry no torque; K_h is
    /// symmetric, positive semi-definite, and annihilates rigid translations and rotations;
    /// its diagonal blocks are those of the matrix-free product.
    #[test]
    fn hinge_viscosity_forces_and_tangent() {
        let m = Mesh::icosphere(3, 4.0, [0.5, -1.0, 2.0]).unwrap();
        let r = Reference::new(&m.vertices, &m.faces);
        let w = unit_weights(&m.vertices, &r.hinges);
        let x0 = noisy(&m, 0.2, 5);
        let n = x0.len();
        // a step of a fresh state to x1: q_e = G c w_e (θ_e(x1) − θ_e(x0))
        let dx = random_field(n, 6);
        let x1: Vec<[f64; 3]> = x0
            .iter()
            .zip(&dx)
            .map(|(a, d)| std::array::from_fn(|i| a[i] + 0.01 * d[i]))
            .collect();
        let (gain, c) = (0.7, 0.3);
        let mut st = at_rest(&r.hinges, &x0);
        let mut f = vec![[0.0; 3]; n];
        step_forces(gain, 0.9, &r.hinges, &w, c, &x1, &mut st, &mut f);
        let (mut fsum, mut tsum) = ([0.0f64; 3], [0.0f64; 3]);
        let fmax = f.iter().flatten().fold(0.0f64, |a, v| a.max(v.abs()));
        for (p, fi) in x1.iter().zip(&f) {
            let t = cross(*p, *fi);
            for i in 0..3 {
                fsum[i] += fi[i];
                tsum[i] += t[i];
            }
        }
        assert!(fsum.iter().all(|v| v.abs() < 1e-12 * fmax * n as f64));
        assert!(tsum.iter().all(|v| v.abs() < 1e-11 * fmax * n as f64));
        // the potential ½ G c Σ w (θ − θ0)² has gradient −f
        let pot = |x: &[[f64; 3]]| -> f64 {
            r.hinges
                .iter()
                .zip(&w)
                .zip(&at_rest(&r.hinges, &x0))
                .map(|((h, we), s)| {
                    let d = dihedral(&corners(x, &h.v)) - s[1];
                    0.5 * gain * c * we * d * d
                })
                .sum()
        };
        let eps = 1e-6;
        let mut worst: f64 = 0.0;
        for node in (0..n).step_by(5) {
            for i in 0..3 {
                let (mut xp, mut xm) = (x1.clone(), x1.clone());
                xp[node][i] += eps;
                xm[node][i] -= eps;
                let fd = -(pot(&xp) - pot(&xm)) / (2.0 * eps);
                worst = worst.max((fd - f[node][i]).abs() / fmax);
            }
        }
        assert!(worst < 1e-5, "forces against the potential: {worst}");

        let mut fr = Vec::new();
        freeze(&r.hinges, &w, c, &x1, &mut fr);
        let (a, b) = (random_field(n, 7), random_field(n, 8));
        let mut ka = vec![[0.0; 3]; n];
        tangent_add(&r.hinges, &fr, &a, &mut ka);
        let mut kb = vec![[0.0; 3]; n];
        tangent_add(&r.hinges, &fr, &b, &mut kb);
        let ab: f64 = kb.iter().zip(&a).map(|(u, v)| dot(*u, *v)).sum();
        let ba: f64 = ka.iter().zip(&b).map(|(u, v)| dot(*u, *v)).sum();
        assert!((ab - ba).abs() < 1e-12 * ab.abs().max(1.0));
        assert!(quad(&r.hinges, &fr, &a) > 0.0);
        let scale = quad(&r.hinges, &fr, &a);
        let trans = vec![[0.3, -0.2, 0.7]; n];
        let omega = [0.2, 0.5, -0.4];
        let rot: Vec<[f64; 3]> = x1.iter().map(|p| cross(omega, *p)).collect();
        assert!(quad(&r.hinges, &fr, &trans) < 1e-12 * scale);
        assert!(quad(&r.hinges, &fr, &rot) < 1e-12 * scale);
        let mut blocks = vec![[[0.0; 3]; 3]; n];
        diagonal_add(&r.hinges, &fr, &mut blocks);
        for node in (0..n).step_by(11) {
            for col in 0..3 {
                let mut e = vec![[0.0; 3]; n];
                e[node][col] = 1.0;
                let mut ke = vec![[0.0; 3]; n];
                tangent_add(&r.hinges, &fr, &e, &mut ke);
                for row in 0..3 {
                    assert!((ke[node][row] - blocks[node][row][col]).abs() < 1e-12);
                }
            }
        }
    }

    /// The filter vanishes under refinement: for a smooth deformation rate of a sphere (an
    /// axisymmetric stretching v = (x, y, −2z)/R, the rate of a tank-treading capsule's shape)
    /// the bending viscosity's dissipation vᵀK_h v stands to the in-plane viscosity's vᵀK v
    /// as c (ℓ/R)² up to a constant, so it falls by 4 when the mesh frequency doubles (measured
    /// between the frequencies 8 → 16 → 32: ×0.25 each within 5 %). For a node-scale
    /// corrugation (random normal displacements) the same ratio is of order one on every mesh
    /// (between 0.1 and 10): the filter acts where it should at every resolution.
    #[test]
    fn hinge_viscosity_vanishes_under_refinement() {
        use crate::membrane::self_mobility::{freeze as freeze_faces, tangent_apply};
        let radius = 6.0;
        let mut smooth = Vec::new();
        let mut rough = Vec::new();
        for freq in [8, 16, 32] {
            let m = Mesh::icosphere(freq, radius, [0.0; 3]).unwrap();
            let r = Reference::new(&m.vertices, &m.faces);
            let w = unit_weights(&m.vertices, &r.hinges);
            let x = &m.vertices;
            let n = x.len();
            let mut fh = Vec::new();
            freeze(&r.hinges, &w, 1.0, x, &mut fh);
            let mut ff = Vec::new();
            freeze_faces(&r, &m.faces, x, &mut ff);
            let kq = |v: &[[f64; 3]]| -> f64 {
                let mut out = vec![[0.0; 3]; n];
                tangent_apply(&r, &m.faces, &ff, v, &mut out);
                out.iter().zip(v).map(|(a, b)| dot(*a, *b)).sum()
            };
            let v: Vec<[f64; 3]> = x
                .iter()
                .map(|p| [p[0] / radius, p[1] / radius, -2.0 * p[2] / radius])
                .collect();
            smooth.push(quad(&r.hinges, &fh, &v) / kq(&v));
            let mut rng = ChaCha8Rng::seed_from_u64(freq as u64);
            let vr: Vec<[f64; 3]> = x
                .iter()
                .map(|p| {
                    let a = rng.random::<f64>() - 0.5;
                    p.map(|c| a * c / radius)
                })
                .collect();
            let vt: Vec<[f64; 3]> = x
                .iter()
                .map(|p| {
                    let a: [f64; 3] = std::array::from_fn(|_| rng.random::<f64>() - 0.5);
                    let nn = dot(a, *p) / dot(*p, *p);
                    std::array::from_fn(|i| a[i] - nn * p[i])
                })
                .collect();
            rough.push(quad(&r.hinges, &fh, &vr) / kq(&vt));
        }
        for k in 0..2 {
            let ratio = smooth[k + 1] / smooth[k];
            assert!(
                (ratio - 0.25).abs() < 0.05 * 0.25,
                "smooth ratio {smooth:?}: {ratio}"
            );
        }
        assert!(rough.iter().all(|&q| (0.1..10.0).contains(&q)), "{rough:?}");
    }
}
