//! Volume and global-area penalties (Krüger 2012, thesis §3.4; Guglietta et al. 2023 §2.2;
//! docs/design.md §3).
//!
//! * Volume: W_V = k_V (V − V0)²/(2 V0), V = Σ_f (x_a − o)·((x_b − o) × (x_c − o))/6 for any
//!   fixed o (here the capsule's first node, to limit round-off far from the origin). Then
//!   ∂V/∂x_a = (x_b − o) × (x_c − o)/6 summed over the faces (a, b, c) at a (cyclically), and
//!   φ_i = −k_V (V − V0)/V0 · ∂V/∂x_i.
//! * Global area (optional, off by default): W_A = k_A (A − A0)²/(2 A0), A = Σ_f A_f with
//!   ∂A_f/∂x_a = ½ (x_b − x_c) × n̂_f, so φ_i = −k_A (A − A0)/A0 · ∂A/∂x_i.
//!
//! Each function *adds* its forces to `out` and returns (current value, energy).

use super::mesh::corners;
use super::tensor::{add3, cross, dot, norm3, scale3, sub3};

/// Enclosed volume about the origin `o`.
pub fn volume_about(x: &[[f64; 3]], faces: &[[u32; 3]], o: [f64; 3]) -> f64 {
    faces
        .iter()
        .map(|f| {
            let [a, b, c] = corners(x, f);
            dot(sub3(a, o), cross(sub3(b, o), sub3(c, o)))
        })
        .sum::<f64>()
        / 6.0
}

/// Total area of the triangles.
pub fn area(x: &[[f64; 3]], faces: &[[u32; 3]]) -> f64 {
    faces
        .iter()
        .map(|f| {
            let [a, b, c] = corners(x, f);
            0.5 * norm3(cross(sub3(b, a), sub3(c, a)))
        })
        .sum()
}

/// Adds the volume-penalty forces; returns (V, W_V). With `k_v = 0` nothing is added.
pub fn add_volume_forces(
    k_v: f64,
    v0: f64,
    x: &[[f64; 3]],
    faces: &[[u32; 3]],
    out: &mut [[f64; 3]],
) -> (f64, f64) {
    let o = x.first().copied().unwrap_or([0.0; 3]);
    let v = volume_about(x, faces, o);
    let energy = k_v * (v - v0) * (v - v0) / (2.0 * v0);
    if k_v != 0.0 {
        add_volume_gradient(-k_v * (v - v0) / v0, x, faces, o, out);
    }
    (v, energy)
}

/// Adds `coef · ∂V/∂x_i` to `out[i]` (gradient taken about the fixed point `o`).
pub fn add_volume_gradient(
    coef: f64,
    x: &[[f64; 3]],
    faces: &[[u32; 3]],
    o: [f64; 3],
    out: &mut [[f64; 3]],
) {
    let s = coef / 6.0;
    for f in faces {
        let [a, b, c] = corners(x, f);
        let (a, b, c) = (sub3(a, o), sub3(b, o), sub3(c, o));
        let ga = cross(b, c);
        let gb = cross(c, a);
        let gc = cross(a, b);
        let (ia, ib, ic) = (f[0] as usize, f[1] as usize, f[2] as usize);
        out[ia] = add3(out[ia], scale3(ga, s));
        out[ib] = add3(out[ib], scale3(gb, s));
        out[ic] = add3(out[ic], scale3(gc, s));
    }
}

/// Adds the global-area-penalty forces; returns (A, W_A). With `k_a = 0` nothing is added.
pub fn add_area_forces(
    k_a: f64,
    a0: f64,
    x: &[[f64; 3]],
    faces: &[[u32; 3]],
    out: &mut [[f64; 3]],
) -> (f64, f64) {
    let a_now = area(x, faces);
    let energy = k_a * (a_now - a0) * (a_now - a0) / (2.0 * a0);
    if k_a != 0.0 {
        let coef = -k_a * (a_now - a0) / a0;
        for f in faces {
            let [a, b, c] = corners(x, f);
            let nv = cross(sub3(b, a), sub3(c, a));
            let n = scale3(nv, 1.0 / norm3(nv));
            let s = 0.5 * coef;
            let (ia, ib, ic) = (f[0] as usize, f[1] as usize, f[2] as usize);
            out[ia] = add3(out[ia], scale3(cross(sub3(b, c), n), s));
            out[ib] = add3(out[ib], scale3(cross(sub3(c, a), n), s));
            out[ic] = add3(out[ic], scale3(cross(sub3(a, b), n), s));
        }
    }
    (a_now, energy)
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;
    use crate::membrane::mesh::Mesh;

    fn perturbed(n: usize) -> Mesh {
        let mut m = Mesh::icosphere(n, 3.0, [20.0, -4.0, 7.0]).unwrap();
        for (i, v) in m.vertices.iter_mut().enumerate() {
            let s = (i as f64 * 0.7).sin() * 0.15;
            v[0] += s;
            v[1] += (i as f64 * 1.3).cos() * 0.1;
            v[2] *= 1.0 + 0.02 * s;
        }
        m
    }

    fn check_fd(energy: impl Fn(&[[f64; 3]]) -> f64, forces: &[[f64; 3]], x: &[[f64; 3]]) {
        let h = 1e-5;
        let fmax = forces.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
        let mut y = x.to_vec();
        for i in (0..x.len()).step_by(7) {
            for d in 0..3 {
                y[i][d] = x[i][d] + h;
                let ep = energy(&y);
                y[i][d] = x[i][d] - h;
                let em = energy(&y);
                y[i][d] = x[i][d];
                let fd = -(ep - em) / (2.0 * h);
                assert!(
                    (fd - forces[i][d]).abs() < 1e-6 * fmax,
                    "node {i} dir {d}: fd {fd} vs {}",
                    forces[i][d]
                );
            }
        }
    }

    #[test]
    fn membrane_volume_force_matches_finite_differences() {
        let m = perturbed(4);
        let v0 = 1.07 * m.volume();
        let k_v = 0.3;
        let mut f = vec![[0.0; 3]; m.vertices.len()];
        let (v, _) = add_volume_forces(k_v, v0, &m.vertices, &m.faces, &mut f);
        assert!((v - m.volume()).abs() < 1e-9 * v);
        let e = |y: &[[f64; 3]]| {
            let v = volume_about(y, &m.faces, [0.0; 3]);
            k_v * (v - v0) * (v - v0) / (2.0 * v0)
        };
        check_fd(e, &f, &m.vertices);
        // net force zero
        let s = f.iter().fold([0.0; 3], |s, v| add3(s, *v));
        let fmax = f.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(norm3(s) < 1e-11 * fmax);
    }

    #[test]
    fn membrane_area_force_matches_finite_differences() {
        let m = perturbed(4);
        let a0 = 0.95 * area(&m.vertices, &m.faces);
        let k_a = 0.2;
        let mut f = vec![[0.0; 3]; m.vertices.len()];
        add_area_forces(k_a, a0, &m.vertices, &m.faces, &mut f);
        let e = |y: &[[f64; 3]]| {
            let a = area(y, &m.faces);
            k_a * (a - a0) * (a - a0) / (2.0 * a0)
        };
        check_fd(e, &f, &m.vertices);
    }
}
