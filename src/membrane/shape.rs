//! Shape analysis of a closed membrane (Guglietta et al. 2023 §2.3; Ramanujan & Pozrikidis
//! 1998; Krüger 2012, thesis; docs/design.md §5).
//!
//! * Volume and volume centroid x_c from the decomposition of the enclosed polyhedron into
//!   tetrahedra (exact for the mesh).
//! * Inertia tensor of the enclosed volume (unit density), the paper's surface formula
//!
//!     I_αβ = (1/5) Σ_f A_f (r² δ_αβ − r_α r_β)(r·n),
//!
//!   r from x_c to the centroid of face f, n its outward unit normal (the divergence theorem
//!   applied to (r²δ − r r) r, with one-point quadrature per face).
//! * Inertia ellipsoid: for the eigenvalues I_k, the ellipsoid of the same volume and inertia
//!   has semi-axes r_k = √(5 (I_1 + I_2 + I_3 − 2 I_k) / (2V)) along the eigenvectors, sorted
//!   r1 ≥ r2 ≥ r3.
//! * Taylor deformation D = (r1 − r3)/(r1 + r3).
//! * Inclination θ: angle of the r1 axis to the x axis, measured in the xz (shear) plane,
//!   θ = atan2(a_z, a_x) folded into (−π/2, π/2] (positive when the long axis points towards
//!   +x and +z, the orientation in a shear flow u_x = γ̇ z). Meaningless for a sphere, and ill
//!   defined when the r1 axis lies along y.

use crate::membrane::mesh::{corners, volume_centroid_of};
use crate::membrane::tensor::{add3, cross, dot, norm3, scale3, sub3};
use nalgebra::{Matrix3, SymmetricEigen};
use serde::{Deserialize, Serialize};

/// Shape descriptors of one capsule.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Shape {
    /// Centroid of the enclosed volume.
    pub centroid: [f64; 3],
    /// Enclosed volume.
    pub volume: f64,
    /// Surface area.
    pub area: f64,
    /// Inertia tensor about the centroid (unit density), row-major.
    pub inertia: [[f64; 3]; 3],
    /// Semi-axes of the inertia ellipsoid, r1 ≥ r2 ≥ r3.
    pub radii: [f64; 3],
    /// Unit axes of r1, r2, r3 (sign: first component with |a| > 1e-12 is positive).
    pub axes: [[f64; 3]; 3],
    /// Taylor deformation D = (r1 − r3)/(r1 + r3).
    pub deformation: f64,
    /// Inclination θ of the r1 axis to x in the xz-plane, radians in (−π/2, π/2].
    pub inclination: f64,
}

/// Shape of the closed, outward-oriented surface with vertices `x` and triangles `faces`
/// (module docs for the formulas).
pub fn analyse(x: &[[f64; 3]], faces: &[[u32; 3]]) -> Shape {
    let (centroid, volume) = volume_centroid_of(x, faces);
    let mut area = 0.0;
    // unique components xx, yy, zz, xy, xz, yz
    let mut t = [0.0f64; 6];
    for f in faces {
        let [a, b, c] = corners(x, f);
        let nv = cross(sub3(b, a), sub3(c, a)); // = 2 A_f n
        area += 0.5 * norm3(nv);
        let r = sub3(scale3(add3(add3(a, b), c), 1.0 / 3.0), centroid);
        let w = 0.1 * dot(r, nv); // A_f (r·n) / 5
        let r2 = dot(r, r);
        t[0] += w * (r2 - r[0] * r[0]);
        t[1] += w * (r2 - r[1] * r[1]);
        t[2] += w * (r2 - r[2] * r[2]);
        t[3] -= w * r[0] * r[1];
        t[4] -= w * r[0] * r[2];
        t[5] -= w * r[1] * r[2];
    }
    let m = [[t[0], t[3], t[4]], [t[3], t[1], t[5]], [t[4], t[5], t[2]]];
    let inertia = Matrix3::from_fn(|i, j| m[i][j]);
    let eig = SymmetricEigen::new(inertia);
    let tr = eig.eigenvalues.sum();
    let mut pairs: Vec<(f64, [f64; 3])> = (0..3)
        .map(|k| {
            let r2 = 5.0 * (tr - 2.0 * eig.eigenvalues[k]) / (2.0 * volume);
            let v = eig.eigenvectors.column(k);
            let mut a = [v[0], v[1], v[2]];
            let n = norm3(a);
            a = scale3(a, 1.0 / n);
            if let Some(&s) = a.iter().find(|c| c.abs() > 1e-12) {
                if s < 0.0 {
                    a = scale3(a, -1.0);
                }
            }
            (r2.max(0.0).sqrt(), a)
        })
        .collect();
    pairs.sort_by(|p, q| q.0.total_cmp(&p.0));
    let radii = [pairs[0].0, pairs[1].0, pairs[2].0];
    let axes = [pairs[0].1, pairs[1].1, pairs[2].1];
    let a1 = axes[0];
    let mut theta = a1[2].atan2(a1[0]);
    if theta > std::f64::consts::FRAC_PI_2 {
        theta -= std::f64::consts::PI;
    } else if theta <= -std::f64::consts::FRAC_PI_2 {
        theta += std::f64::consts::PI;
    }
    Shape {
        centroid,
        volume,
        area,
        inertia: m,
        radii,
        axes,
        deformation: (radii[0] - radii[2]) / (radii[0] + radii[2]),
        inclination: theta,
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;
    use crate::membrane::mesh::Mesh;

    /// Icosphere mapped onto the ellipsoid with semi-axes (a, b, c) along x, y, z, then rotated
    /// by `theta` in the xz-plane (x → x cos θ − z sin θ … so that the a-axis ends at angle θ
    /// from x towards +z) and shifted.
    pub(crate) fn ellipsoid(n: usize, abc: [f64; 3], theta: f64, shift: [f64; 3]) -> Mesh {
        let mut m = Mesh::icosphere(n, 1.0, [0.0; 3]).unwrap();
        let (s, c) = theta.sin_cos();
        for v in &mut m.vertices {
            let p = [v[0] * abc[0], v[1] * abc[1], v[2] * abc[2]];
            *v = [
                c * p[0] - s * p[2] + shift[0],
                p[1] + shift[1],
                s * p[0] + c * p[2] + shift[2],
            ];
        }
        m
    }

    #[test]
    fn shape_sphere() {
        let r = 8.0;
        let m = Mesh::icosphere(11, r, [3.0, 4.0, 5.0]).unwrap();
        let s = analyse(&m.vertices, &m.faces);
        // measured: r_i = 0.99796 R (one-point quadrature on an inscribed mesh)
        for ri in s.radii {
            assert!((ri / r - 1.0).abs() < 3e-3, "{ri}");
        }
        assert!(s.deformation < 1e-12, "{}", s.deformation);
        assert!((s.volume - m.volume()).abs() < 1e-9 * s.volume);
        assert!((s.area - m.area()).abs() < 1e-9 * s.area);
        assert!(norm3(sub3(s.centroid, [3.0, 4.0, 5.0])) < 1e-9);
    }

    #[test]
    fn shape_ellipsoids_radii_inclination_deformation() {
        for (abc, theta_deg) in [
            ([10.0, 8.0, 6.0], 30.0),
            ([9.0, 7.5, 7.0], -20.0),
            ([12.0, 6.0, 6.5], 60.0),
            ([10.0, 8.0, 9.0], 5.0),
            ([10.0, 7.0, 6.0], 90.0),
        ] {
            let th = f64::to_radians(theta_deg);
            let m = ellipsoid(11, abc, th, [50.0, -3.0, 17.0]);
            let s = analyse(&m.vertices, &m.faces);
            let mut want = abc;
            want.sort_by(|p, q| q.total_cmp(p));
            for k in 0..3 {
                let e = s.radii[k] / want[k] - 1.0;
                assert!(
                    e.abs() < 5e-3,
                    "{abc:?} r{k}: {} vs {}",
                    s.radii[k],
                    want[k]
                );
            }
            let d_exact = (want[0] - want[2]) / (want[0] + want[2]);
            assert!(
                (s.deformation - d_exact).abs() < 2e-3,
                "{} vs {d_exact}",
                s.deformation
            );
            // the r1 axis is the rotated x axis; θ = 90° folds to +90°
            let mut dth = s.inclination - th;
            if dth > std::f64::consts::FRAC_PI_2 {
                dth -= std::f64::consts::PI;
            }
            assert!(
                dth.abs().to_degrees() < 0.2,
                "{abc:?}: θ {}",
                s.inclination.to_degrees()
            );
            assert!(s.inclination > -std::f64::consts::FRAC_PI_2);
            assert!(s.inclination <= std::f64::consts::FRAC_PI_2);
        }
    }
}
