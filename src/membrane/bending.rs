//! Bending resistance of a triangulated membrane: the dihedral-angle model (Gompper & Kroll
//! 1996; Fedosov, Caswell & Karniadakis 2010, Biophys. J. 98, 2215; Krüger 2012, thesis §3.3).
//!
//! Each edge e shared by two faces carries the energy
//!
//! ```text
//! E_e = k_b [1 − cos(θ_e − θ_e⁰)],   k_b = 2√3 κ,
//! ```
//!
//! θ_e the signed angle between the two outward face normals (positive where the surface is
//! convex), θ_e⁰ its value in the reference (stress-free) shape, κ the Helfrich bending
//! modulus. On a fine, nearly equilateral triangulation (side l, 2√3/l² edges per area, θ_e ≈
//! c_n l/√3 with c_n the normal curvature across the edge) Σ_e k_b θ_e²/2 → (k_b/(2√3)) ∮ … :
//! for a sphere that is (κ/2)∮(2H)² dA = 8πκ exactly when k_b = 2√3 κ, the calibration used
//! here and checked by the test below. The dihedral model is not exactly Helfrich: for
//! cylindrical bending the same k_b gives 1.5 κ (the mean of c_n² over the three edge
//! directions weighs the two principal curvatures differently from (2H)²), the known ambiguity
//! of the mapping.
//!
//! Capsules in the paper have no bending resistance (its §3.1: "a bending energy … can inhibit
//! the emergence of these wrinkles", Yazdani & Bagchi 2013), and `capsule.bending = 0`
//! reproduces it. A small κ/(k_S R²) keeps grid-scale wrinkles, which a membrane under
//! compressive (viscous) tension forms without it, from folding the mesh.
//!
//! **Forces.** F_i = −k_b sin(θ − θ⁰) ∂θ/∂x_i with the exact gradient of the dihedral angle
//! (Bridson, Marino & Fedkiw 2003): for the edge a→b, face A = (a, b, c) and face B = (b, a, d)
//! with unit normals n_A, n_B and heights h_c, h_d of c and d above the edge line,
//!
//! ```text
//! ∂θ/∂c = −n_A / h_c,   ∂θ/∂d = −n_B / h_d,
//! ∂θ/∂a = −(1 − t_c) ∂θ/∂c − (1 − t_d) ∂θ/∂d,   ∂θ/∂b = −t_c ∂θ/∂c − t_d ∂θ/∂d,
//! ```
//!
//! t_p = (p − a)·(b − a)/|b − a|² the position of p's foot along the edge. The four sum to zero
//! (no net force) and give no net torque, so bending adds nothing to a capsule's total force.

use super::tensor::{cross, dot, norm3, scale3, sub3};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// An interior edge a→b with its two opposite vertices: face A = (a, b, c) and face B = (b, a, d),
/// both oriented outward, and the reference dihedral angle θ⁰.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Hinge {
    /// Vertices a, b (the edge), c (opposite in face A), d (opposite in face B).
    pub v: [u32; 4],
    /// Reference dihedral angle θ⁰.
    pub theta0: f64,
}

/// The hinges of a closed, consistently oriented mesh (every edge shared by two faces, see
/// [`super::mesh::Mesh::validate`]), in a fixed order (by the faces' order), with θ⁰ taken from
/// the positions `x0` of the reference shape.
pub fn hinges(x0: &[[f64; 3]], faces: &[[u32; 3]]) -> Vec<Hinge> {
    // Directed edge (a, b) → the vertex opposite to it in the face that holds it.
    let mut opposite: HashMap<(u32, u32), u32> = HashMap::with_capacity(3 * faces.len());
    for f in faces {
        for k in 0..3 {
            opposite.insert((f[k], f[(k + 1) % 3]), f[(k + 2) % 3]);
        }
    }
    let mut out = Vec::with_capacity(3 * faces.len() / 2);
    for f in faces {
        for k in 0..3 {
            let (a, b, c) = (f[k], f[(k + 1) % 3], f[(k + 2) % 3]);
            // Each undirected edge once: from the face that holds it as a→b with a < b.
            if a < b {
                if let Some(&d) = opposite.get(&(b, a)) {
                    let v = [a, b, c, d];
                    out.push(Hinge {
                        v,
                        theta0: dihedral(&points(x0, &v)),
                    });
                }
            }
        }
    }
    out
}

#[inline]
fn points(x: &[[f64; 3]], v: &[u32; 4]) -> [[f64; 3]; 4] {
    v.map(|i| x[i as usize])
}

/// The unnormalised outward normals n_A = e × (c − a), n_B = (d − a) × e of the hinge's two
/// faces, the edge e = b − a and the signed dihedral angle θ, for corners p = [a, b, c, d].
struct HingeGeometry {
    e: [f64; 3],
    na: [f64; 3],
    nb: [f64; 3],
    theta: f64,
}

#[inline]
fn geometry(p: &[[f64; 3]; 4]) -> HingeGeometry {
    let [a, b, c, d] = *p;
    let e = sub3(b, a);
    let na = cross(e, sub3(c, a));
    let nb = cross(sub3(d, a), e);
    // sin θ |na||nb| = (na × nb)·ê: positive on a convex ridge.
    let s = dot(cross(na, nb), e) / norm3(e);
    HingeGeometry {
        e,
        na,
        nb,
        theta: s.atan2(dot(na, nb)),
    }
}

/// Signed dihedral angle at the edge a→b of the hinge with corners p = [a, b, c, d]: the angle
/// between the outward normals of (a, b, c) and (b, a, d), positive where the surface is convex.
#[inline]
pub fn dihedral(p: &[[f64; 3]; 4]) -> f64 {
    geometry(p).theta
}

/// The hinge energy k_b [1 − cos(θ − θ⁰)].
#[inline]
fn hinge_energy(k_b: f64, h: &Hinge, theta: f64) -> f64 {
    k_b * (1.0 - (theta - h.theta0).cos())
}

/// The dihedral angle of the hinge with corners p = [a, b, c, d] and its gradient with respect
/// to the four corners (the formulas of the module docs).
#[inline]
pub fn dihedral_and_gradient(p: &[[f64; 3]; 4]) -> (f64, [[f64; 3]; 4]) {
    let HingeGeometry { e, na, nb, theta } = geometry(p);
    let [a, _, c, d] = *p;
    let e2 = dot(e, e);
    let le = e2.sqrt();
    // |na| = 2 area_A = h_c |e|  ⇒  n̂_A / h_c = na |e| / |na|².
    let gc = scale3(na, -le / dot(na, na));
    let gd = scale3(nb, -le / dot(nb, nb));
    let tc = dot(sub3(c, a), e) / e2;
    let td = dot(sub3(d, a), e) / e2;
    let ga: [f64; 3] = std::array::from_fn(|i| -(1.0 - tc) * gc[i] - (1.0 - td) * gd[i]);
    let gb: [f64; 3] = std::array::from_fn(|i| -tc * gc[i] - td * gd[i]);
    (theta, [ga, gb, gc, gd])
}

/// Energy and forces (added to `out`) of one hinge, k_b [1 − cos(θ − θ⁰)].
#[inline]
fn hinge_forces(k_b: f64, h: &Hinge, p: &[[f64; 3]; 4], out: &mut [[f64; 3]; 4]) -> f64 {
    let (theta, g) = dihedral_and_gradient(p);
    let k = -k_b * (theta - h.theta0).sin();
    for (o, gk) in out.iter_mut().zip(&g) {
        for i in 0..3 {
            o[i] += k * gk[i];
        }
    }
    hinge_energy(k_b, h, theta)
}

/// k_b of the dihedral model for the Helfrich modulus κ: k_b = 2√3 κ (module docs).
pub fn dihedral_modulus(kappa: f64) -> f64 {
    2.0 * 3f64.sqrt() * kappa
}

/// Adds the bending forces of one capsule (nodes `x`, its `hinges`) to `forces` in hinge order
/// and returns the bending energy Σ_e k_b [1 − cos(θ_e − θ_e⁰)].
pub fn add_bending_forces(
    k_b: f64,
    hinges: &[Hinge],
    x: &[[f64; 3]],
    forces: &mut [[f64; 3]],
) -> f64 {
    let mut energy = 0.0;
    for h in hinges {
        let p = points(x, &h.v);
        let mut f = [[0.0; 3]; 4];
        energy += hinge_forces(k_b, h, &p, &mut f);
        for (k, &v) in h.v.iter().enumerate() {
            let o = &mut forces[v as usize];
            for i in 0..3 {
                o[i] += f[k][i];
            }
        }
    }
    energy
}

/// The bending energy of one capsule (no forces).
pub fn bending_energy(k_b: f64, hinges: &[Hinge], x: &[[f64; 3]]) -> f64 {
    hinges
        .iter()
        .map(|h| hinge_energy(k_b, h, dihedral(&points(x, &h.v))))
        .sum()
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;
    use crate::membrane::Mesh;

    fn perturbed(m: &Mesh, amp: f64, seed: u64) -> Vec<[f64; 3]> {
        let mut s = seed;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        m.vertices
            .iter()
            .map(|v| [v[0] + amp * rnd(), v[1] + amp * rnd(), v[2] + amp * rnd()])
            .collect()
    }

    /// A closed mesh has 3F/2 hinges; the sphere's edges are convex (θ⁰ > 0) and the energy of
    /// the reference shape is 0.
    #[test]
    fn membrane_bending_hinges_of_a_sphere() {
        let m = Mesh::icosphere(6, 5.0, [0.0; 3]).unwrap();
        let h = hinges(&m.vertices, &m.faces);
        assert_eq!(h.len(), 3 * m.faces.len() / 2);
        assert!(h.iter().all(|h| h.theta0 > 0.0 && h.theta0 < 0.5));
        assert_eq!(bending_energy(1.0, &h, &m.vertices), 0.0);
    }

    /// Forces are minus the gradient of the energy: central differences, step 1e-6, on a
    /// randomly perturbed sphere (relative error < 1e-6, the O(h²) truncation and round-off of
    /// energies ~1), and they sum to zero force and torque (to round-off).
    #[test]
    fn membrane_bending_forces_match_energy_gradient() {
        let m = Mesh::icosphere(3, 4.0, [1.0, -2.0, 0.5]).unwrap();
        let h = hinges(&m.vertices, &m.faces);
        let x = perturbed(&m, 0.4, 7);
        let k_b = 0.37;
        let mut f = vec![[0.0; 3]; x.len()];
        add_bending_forces(k_b, &h, &x, &mut f);
        let eps = 1e-6;
        let mut max_err: f64 = 0.0;
        let mut max_f: f64 = 0.0;
        for n in 0..x.len() {
            for i in 0..3 {
                let mut xp = x.clone();
                xp[n][i] += eps;
                let mut xm = x.clone();
                xm[n][i] -= eps;
                let g = (bending_energy(k_b, &h, &xp) - bending_energy(k_b, &h, &xm)) / (2.0 * eps);
                max_err = max_err.max((f[n][i] + g).abs());
                max_f = max_f.max(f[n][i].abs());
            }
        }
        assert!(max_f > 1e-2, "forces vanish: {max_f}");
        assert!(
            max_err < 1e-6 * max_f,
            "max |F + ∇E| = {max_err}, max |F| = {max_f}"
        );
        let mut tot = [0.0; 3];
        let mut torque = [0.0; 3];
        for n in 0..x.len() {
            let t = cross(x[n], f[n]);
            for i in 0..3 {
                tot[i] += f[n][i];
                torque[i] += t[i];
            }
        }
        assert!(tot.iter().all(|v| v.abs() < 1e-12 * max_f), "{tot:?}");
        assert!(torque.iter().all(|v| v.abs() < 1e-11 * max_f), "{torque:?}");
    }

    /// Continuum limit: a sphere bent from a flat reference (θ⁰ = 0) has Helfrich energy
    /// (κ/2)∮(2/R)² dA = 8πκ, whatever R. The icosphere's edges are not all equilateral, so the
    /// discrete energy approaches it to a few per cent (tolerance 5 %), and it must not depend
    /// on the refinement by more than that.
    #[test]
    fn membrane_bending_sphere_energy_is_eight_pi_kappa() {
        let kappa = 1.0;
        for (n, r) in [(8, 5.0), (16, 9.0)] {
            let m = Mesh::icosphere(n, r, [0.0; 3]).unwrap();
            let mut h = hinges(&m.vertices, &m.faces);
            h.iter_mut().for_each(|h| h.theta0 = 0.0);
            let e = bending_energy(dihedral_modulus(kappa), &h, &m.vertices);
            let want = 8.0 * std::f64::consts::PI * kappa;
            assert!(
                (e / want - 1.0).abs() < 0.05,
                "n = {n}: E = {e}, 8πκ = {want}"
            );
        }
    }

    /// A flat hinge has θ = 0; folding c up by the angle α about the edge gives θ = −α (a
    /// concave fold: the outward normals turn towards each other) and folding it down +α.
    #[test]
    fn membrane_bending_dihedral_sign_and_value() {
        let a = [0.0, 0.0, 0.0];
        let b = [1.0, 0.0, 0.0];
        let d = [0.5, -1.0, 0.0];
        for alpha in [0.1f64, 0.7, 2.0] {
            let up = [0.5, alpha.cos(), alpha.sin()];
            let down = [0.5, alpha.cos(), -alpha.sin()];
            assert!((dihedral(&[a, b, up, d]) + alpha).abs() < 1e-14);
            assert!((dihedral(&[a, b, down, d]) - alpha).abs() < 1e-14);
        }
        assert_eq!(dihedral(&[a, b, [0.5, 1.0, 0.0], d]), 0.0);
    }
}
