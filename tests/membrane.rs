//! End-to-end tests of the membrane module (issue 3): elastic forces against finite
//! differences, invariances, analytic stretch energies and patch tensions, the Maxwell branch,
//! volume penalty, shape analysis through the container, thread-count independence, files.

#![allow(clippy::needless_range_loop)]

use capsflow::membrane::maxwell_viscosity::{from_lanes, to_lanes};
use capsflow::membrane::mesh_io::{read_mesh, read_mesh_scaled, write_mesh};
use capsflow::membrane::tensor::{add3, cross, dot, norm3, scale3, sub3};
use capsflow::membrane::{
    capsule_energy, capsule_forces, Capsules, LawKind, MaxwellState, MembraneParams, Mesh, Model,
    Reference, Sym2,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

type V3 = [f64; 3];

fn max_abs(v: &[V3]) -> f64 {
    v.iter().flatten().fold(0.0f64, |m, x| m.max(x.abs()))
}

fn net_force_torque(x: &[V3], f: &[V3]) -> (V3, V3) {
    let mut force = [0.0; 3];
    let mut torque = [0.0; 3];
    for (xi, fi) in x.iter().zip(f) {
        force = add3(force, *fi);
        torque = add3(torque, cross(*xi, *fi));
    }
    (force, torque)
}

/// Icosphere with every node moved randomly by up to `amp` (times R) in each direction.
fn perturbed_sphere(n: usize, r: f64, centre: V3, amp: f64, seed: u64) -> (Mesh, Vec<V3>) {
    let m = Mesh::icosphere(n, r, centre).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let x = m
        .vertices
        .iter()
        .map(|v| {
            let d: V3 = [
                rng.random_range(-amp..amp),
                rng.random_range(-amp..amp),
                rng.random_range(-amp..amp),
            ];
            // plus a global stretch so that the strain is not just noise
            let s = [1.15, 0.95, 0.9];
            let p = sub3(*v, centre);
            add3(
                add3([p[0] * s[0], p[1] * s[1], p[2] * s[2]], scale3(d, r)),
                centre,
            )
        })
        .collect();
    (m, x)
}

fn elastic_only(model: &Model, r: &Reference, faces: &[[u32; 3]], x: &[V3]) -> Vec<V3> {
    let mut e = vec![[0.0; 3]; x.len()];
    let mut v = vec![[0.0; 3]; x.len()];
    let mut st = to_lanes(&vec![MaxwellState::at_rest(Sym2::IDENTITY); faces.len()]);
    capsule_forces(model, r, faces, x, &mut st, 1.0, &mut e, &mut v);
    e
}

fn params_for(law: LawKind) -> MembraneParams {
    match law {
        LawKind::Skalak => MembraneParams::skalak(0.7, 1.9),
        LawKind::NeoHookean => MembraneParams::neo_hookean(0.7),
    }
}

/// φ_i = −∂W/∂x_i by central differences, every component of every node, both laws, with and
/// without the volume, area and bending terms.
#[test]
fn membrane_elastic_forces_match_finite_differences() {
    for law in [LawKind::Skalak, LawKind::NeoHookean] {
        for (k_v, k_area, kappa) in [(0.0, 0.0, 0.0), (0.4, 0.3, 0.0), (0.4, 0.0, 0.05)] {
            let (m, x) = perturbed_sphere(3, 2.0, [3.0, -1.0, 0.5], 0.04, 7);
            let reference = Reference::new(&m.vertices, &m.faces);
            let p = MembraneParams {
                k_v,
                k_area,
                kappa,
                ..params_for(law)
            };
            let model = Model::new(&p);
            let f = elastic_only(&model, &reference, &m.faces, &x);
            let fmax = max_abs(&f);
            assert!(fmax > 1e-2, "test deformation too small");
            let h = 1e-5;
            let mut y = x.clone();
            let mut worst: f64 = 0.0;
            for i in 0..x.len() {
                for d in 0..3 {
                    y[i][d] = x[i][d] + h;
                    let ep = capsule_energy(&model, &reference, &m.faces, &y);
                    y[i][d] = x[i][d] - h;
                    let em = capsule_energy(&model, &reference, &m.faces, &y);
                    y[i][d] = x[i][d];
                    let fd = -(ep - em) / (2.0 * h);
                    worst = worst.max((fd - f[i][d]).abs() / fmax);
                }
            }
            assert!(
                worst < 1e-6,
                "{law:?} k_v {k_v} κ {kappa}: relative error {worst:e}"
            );
        }
    }
}

#[test]
fn membrane_elastic_net_force_torque_zero_and_rest_state() {
    for law in [LawKind::Skalak, LawKind::NeoHookean] {
        let p = MembraneParams {
            k_v: 0.5,
            kappa: 0.3,
            ..params_for(law)
        };
        let model = Model::new(&p);
        let (m, x) = perturbed_sphere(5, 8.0, [40.0, 12.0, -7.0], 0.03, 3);
        let reference = Reference::new(&m.vertices, &m.faces);
        let f = elastic_only(&model, &reference, &m.faces, &x);
        let (nf, nt) = net_force_torque(&x, &f);
        let fmax = max_abs(&f);
        assert!(norm3(nf) < 1e-12 * fmax * x.len() as f64, "{nf:?}");
        // torque about the origin, lever ≈ 45
        assert!(norm3(nt) < 1e-12 * 50.0 * fmax * x.len() as f64, "{nt:?}");
        // at rest: zero energy and forces (round-off relative to k_S·edge)
        let f0 = elastic_only(&model, &reference, &m.faces, &m.vertices);
        assert!(max_abs(&f0) < 1e-13 * p.k_s * 8.0, "{}", max_abs(&f0));
        let w0 = capsule_energy(&model, &reference, &m.faces, &m.vertices);
        assert!(w0.abs() < 1e-13 * p.k_s * reference.area0, "{w0}");
    }
}

fn rotation(axis: V3, angle: f64) -> [[f64; 3]; 3] {
    let a = scale3(axis, 1.0 / norm3(axis));
    let (s, c) = angle.sin_cos();
    let t = 1.0 - c;
    [
        [
            t * a[0] * a[0] + c,
            t * a[0] * a[1] - s * a[2],
            t * a[0] * a[2] + s * a[1],
        ],
        [
            t * a[0] * a[1] + s * a[2],
            t * a[1] * a[1] + c,
            t * a[1] * a[2] - s * a[0],
        ],
        [
            t * a[0] * a[2] - s * a[1],
            t * a[1] * a[2] + s * a[0],
            t * a[2] * a[2] + c,
        ],
    ]
}

fn apply(q: &[[f64; 3]; 3], v: V3) -> V3 {
    [dot(q[0], v), dot(q[1], v), dot(q[2], v)]
}

#[test]
fn membrane_rigid_motion_invariance() {
    for law in [LawKind::Skalak, LawKind::NeoHookean] {
        let p = MembraneParams {
            k_v: 0.3,
            ..params_for(law)
        };
        let model = Model::new(&p);
        let (m, x) = perturbed_sphere(4, 3.0, [0.0; 3], 0.03, 11);
        let reference = Reference::new(&m.vertices, &m.faces);
        let f = elastic_only(&model, &reference, &m.faces, &x);
        let w = capsule_energy(&model, &reference, &m.faces, &x);
        let q = rotation([0.3, -1.0, 0.7], 1.234);
        let shift = [5.0, -2.0, 11.0];
        let y: Vec<V3> = x.iter().map(|v| add3(apply(&q, *v), shift)).collect();
        let g = elastic_only(&model, &reference, &m.faces, &y);
        let wy = capsule_energy(&model, &reference, &m.faces, &y);
        assert!((w - wy).abs() < 1e-12 * w.abs(), "{w} vs {wy}");
        let fmax = max_abs(&f);
        for (fi, gi) in f.iter().zip(&g) {
            let rf = apply(&q, *fi);
            assert!(norm3(sub3(rf, *gi)) < 1e-11 * fmax);
        }
    }
}

/// x → λ x: C = λ² 1, I1 = 2(λ² − 1), I2 = λ⁴ − 1. Skalak in Barthès-Biesel's form with
/// G_s = k_S/3, C = k_α/k_S: W = A0 G_s/4 (I1² + 2I1 − 2I2 + C I2²); neo-Hookean
/// W = A0 k_S/6 (2λ² − 3 + λ⁻⁴).
#[test]
fn membrane_isotropic_stretch_energy_analytic() {
    let m = Mesh::icosphere(4, 2.0, [1.0, 2.0, 3.0]).unwrap();
    let reference = Reference::new(&m.vertices, &m.faces);
    let (k_s, k_a) = (0.7, 1.9);
    for lam in [0.8, 0.95, 1.0, 1.1, 1.5, 2.0] {
        let x: Vec<V3> = m
            .vertices
            .iter()
            .map(|v| add3(scale3(sub3(*v, [1.0, 2.0, 3.0]), lam), [1.0, 2.0, 3.0]))
            .collect();
        let i1: f64 = 2.0 * (lam * lam - 1.0);
        let i2: f64 = lam.powi(4) - 1.0;
        let gs = k_s / 3.0;
        let want_sk =
            reference.area0 * gs / 4.0 * (i1 * i1 + 2.0 * i1 - 2.0 * i2 + k_a / k_s * i2 * i2);
        let want_nh = reference.area0 * k_s / 6.0 * (2.0 * lam * lam - 3.0 + lam.powi(-4));
        let sk = capsule_energy(
            &Model::new(&MembraneParams::skalak(k_s, k_a)),
            &reference,
            &m.faces,
            &x,
        );
        let nh = capsule_energy(
            &Model::new(&MembraneParams::neo_hookean(k_s)),
            &reference,
            &m.faces,
            &x,
        );
        assert!(
            (sk - want_sk).abs() <= 1e-12 * want_sk.abs().max(1e-300) + 1e-14,
            "λ {lam}: {sk} vs {want_sk}"
        );
        assert!(
            (nh - want_nh).abs() <= 1e-12 * want_nh.abs().max(1e-300) + 1e-14,
            "λ {lam}: {nh} vs {want_nh}"
        );
    }
}

/// A flat rectangular patch L × W in the xy-plane, nx × ny squares, alternating diagonals.
struct Patch {
    x0: Vec<V3>,
    faces: Vec<[u32; 3]>,
    l: f64,
    w: f64,
}

fn patch(nx: usize, ny: usize, l: f64, w: f64) -> Patch {
    let mut x0 = Vec::new();
    for j in 0..=ny {
        for i in 0..=nx {
            x0.push([l * i as f64 / nx as f64, w * j as f64 / ny as f64, 0.0]);
        }
    }
    let id = |i: usize, j: usize| (j * (nx + 1) + i) as u32;
    let mut faces = Vec::new();
    for j in 0..ny {
        for i in 0..nx {
            let (a, b, c, d) = (id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1));
            if (i + j) % 2 == 0 {
                faces.push([a, b, c]);
                faces.push([a, c, d]);
            } else {
                faces.push([a, b, d]);
                faces.push([b, c, d]);
            }
        }
    }
    Patch { x0, faces, l, w }
}

impl Patch {
    fn stretched(&self, l1: f64, l2: f64) -> Vec<V3> {
        self.x0
            .iter()
            .map(|v| [l1 * v[0], l2 * v[1], 0.0])
            .collect()
    }
    /// Tensions (force per current length) from the nodal forces on the right and top edges.
    fn tensions(&self, f: &[V3], l1: f64, l2: f64) -> (f64, f64) {
        let mut fx = 0.0;
        let mut fy = 0.0;
        for (v, fi) in self.x0.iter().zip(f) {
            if (v[0] - self.l).abs() < 1e-12 {
                fx += fi[0];
            }
            if (v[1] - self.w).abs() < 1e-12 {
                fy += fi[1];
            }
        }
        (-fx / (l2 * self.w), -fy / (l1 * self.l))
    }
}

/// Analytic principal tensions (G_s = k_S/3): Skalak (Barthès-Biesel) and neo-Hookean.
fn analytic_tensions(law: LawKind, k_s: f64, c: f64, l1: f64, l2: f64) -> (f64, f64) {
    let gs = k_s / 3.0;
    let t = |a: f64, b: f64| match law {
        LawKind::Skalak => gs * a / b * (a * a - 1.0 + c * b * b * (a * a * b * b - 1.0)),
        LawKind::NeoHookean => gs / (a * b) * (a * a - 1.0 / (a * a * b * b)),
    };
    (t(l1, l2), t(l2, l1))
}

fn bisect(mut lo: f64, mut hi: f64, g: impl Fn(f64) -> f64) -> f64 {
    let glo = g(lo);
    assert!(glo * g(hi) <= 0.0, "no bracket");
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if (g(mid) > 0.0) == (glo > 0.0) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// Uniaxial tension (T2 = 0) of a flat patch: the transverse stretch λ2 and the tension T1
/// measured from the patch's nodal forces follow the analytic Skalak and neo-Hookean curves.
#[test]
fn membrane_uniaxial_patch_tension_follows_analytic_curves() {
    let pt = patch(6, 4, 3.0, 2.0);
    let reference = Reference::new(&pt.x0, &pt.faces);
    let k_s = 0.4;
    for (law, c) in [
        (LawKind::Skalak, 1.0),
        (LawKind::Skalak, 5.0),
        (LawKind::NeoHookean, 0.0),
    ] {
        let p = match law {
            LawKind::Skalak => MembraneParams::skalak(k_s, c * k_s),
            LawKind::NeoHookean => MembraneParams::neo_hookean(k_s),
        };
        let model = Model::new(&p);
        let measured = |l1: f64, l2: f64| {
            let x = pt.stretched(l1, l2);
            let f = elastic_only(&model, &reference, &pt.faces, &x);
            pt.tensions(&f, l1, l2)
        };
        // biaxial check of the tensions themselves
        for (l1, l2) in [(1.3, 0.9), (0.8, 1.1), (2.0, 1.5)] {
            let (t1, t2) = measured(l1, l2);
            let (a1, a2) = analytic_tensions(law, k_s, c, l1, l2);
            assert!(
                (t1 - a1).abs() < 1e-10 * a1.abs().max(k_s),
                "{law:?} T1 {t1} vs {a1}"
            );
            assert!(
                (t2 - a2).abs() < 1e-10 * a2.abs().max(k_s),
                "{law:?} T2 {t2} vs {a2}"
            );
        }
        for l1 in [0.8, 1.05, 1.2, 1.5, 2.0, 3.0] {
            let l2_meas = bisect(0.2, 1.6, |l2| measured(l1, l2).1);
            let l2_ana = bisect(0.2, 1.6, |l2| analytic_tensions(law, k_s, c, l1, l2).1);
            assert!(
                (l2_meas - l2_ana).abs() < 1e-9,
                "{law:?} λ1 {l1}: λ2 {l2_meas} vs {l2_ana}"
            );
            if law == LawKind::NeoHookean {
                assert!((l2_ana - l1.powf(-0.5)).abs() < 1e-9);
            }
            let t1 = measured(l1, l2_meas).0;
            let a1 = analytic_tensions(law, k_s, c, l1, l2_ana).0;
            assert!(
                (t1 - a1).abs() < 1e-8 * a1.abs(),
                "{law:?} λ1 {l1}: T1 {t1} vs {a1}"
            );
        }
        // strain hardening (Skalak) vs softening (neo-Hookean) at large stretch
        let (l1, l2) = (
            3.0,
            bisect(0.2, 1.6, |l2| analytic_tensions(law, k_s, c, 3.0, l2).1),
        );
        let t_small = analytic_tensions(
            law,
            k_s,
            c,
            1.01,
            bisect(0.2, 1.6, |l2| analytic_tensions(law, k_s, c, 1.01, l2).1),
        )
        .0 / 0.01;
        let secant = analytic_tensions(law, k_s, c, l1, l2).0 / 2.0;
        match law {
            LawKind::Skalak => assert!(secant > t_small),
            LawKind::NeoHookean => assert!(secant < t_small),
        }
    }
}

fn visc_params(mu_m: f64, e_m: Option<f64>) -> MembraneParams {
    MembraneParams {
        mu_m,
        e_m,
        ..MembraneParams::skalak(0.1, 0.1)
    }
}

/// Runs a prescribed motion through `capsule_forces`, one call per step (positions `pos(s)` for
/// steps s = 1..=n, history starting unstressed at `x_start`), calling
/// `each(s, positions, viscous forces, states)` after every step.
#[allow(clippy::too_many_arguments)]
fn run_history(
    model: &Model,
    reference: &Reference,
    faces: &[[u32; 3]],
    x_start: &[V3],
    dt: f64,
    steps: usize,
    pos: impl Fn(usize) -> Vec<V3>,
    mut each: impl FnMut(usize, &[V3], &[V3], &[MaxwellState]),
) {
    let st: Vec<MaxwellState> = faces
        .iter()
        .zip(&reference.faces)
        .map(|(f, r)| {
            let xc = [
                x_start[f[0] as usize],
                x_start[f[1] as usize],
                x_start[f[2] as usize],
            ];
            let fg = capsflow::membrane::law::deformation_gradient(&xc, r);
            MaxwellState::at_rest(capsflow::membrane::law::cauchy_green(&fg))
        })
        .collect();
    let mut blocks = to_lanes(&st);
    let mut e = vec![[0.0; 3]; x_start.len()];
    let mut v = vec![[0.0; 3]; x_start.len()];
    for s in 1..=steps {
        let x = pos(s);
        capsule_forces(model, reference, faces, &x, &mut blocks, dt, &mut e, &mut v);
        each(s, &x, &v, &from_lanes(&blocks, faces.len()));
    }
}

/// Any history of rigid motions (random rotations and translations every step) leaves C
/// unchanged, so the Maxwell stress and the viscous forces stay zero to round-off.
#[test]
fn membrane_viscosity_no_stress_under_rigid_motion() {
    let (m, x) = perturbed_sphere(3, 4.0, [2.0, 2.0, 2.0], 0.02, 5);
    let reference = Reference::new(&m.vertices, &m.faces);
    for e_m in [Some(0.05), None] {
        let model = Model::new(&visc_params(2.0, e_m));
        let mut rng = ChaCha8Rng::seed_from_u64(99);
        let motions: Vec<([[f64; 3]; 3], V3)> = (0..=50)
            .map(|_| {
                let ax = [
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    0.5,
                ];
                let q = rotation(ax, rng.random_range(-0.3..0.3));
                (
                    q,
                    [
                        rng.random_range(-1.0..1.0),
                        0.3,
                        rng.random_range(-1.0..1.0),
                    ],
                )
            })
            .collect();
        // compose: x_s = Q_s ... Q_1 x + Σ shifts
        let mut frames = vec![x.clone()];
        for (q, t) in &motions[1..] {
            let last = frames.last().unwrap();
            frames.push(last.iter().map(|v| add3(apply(q, *v), *t)).collect());
        }
        run_history(
            &model,
            &reference,
            &m.faces,
            &x,
            0.5,
            50,
            |s| frames[s].clone(),
            |_, _, v, st| {
                assert!(max_abs(v) < 1e-11, "viscous force {}", max_abs(v));
                for s in st {
                    assert!(s.s_m.max_abs() < 1e-11);
                }
            },
        );
    }
}

/// Flat patch stretched at constant true rate ε̇ along x (λ2 = 1): the viscous tension measured
/// from the nodal forces follows the exact solution of S + t_M Ṡ = 2μ_m ε̇ e^{−ε̇t} pushed
/// forward, σ = λ S, and approaches 2μ_m ε̇ with time constant t_M.
#[test]
fn membrane_viscosity_patch_extension_relaxes_with_t_m() {
    let pt = patch(4, 3, 2.0, 1.5);
    let reference = Reference::new(&pt.x0, &pt.faces);
    let (mu, tm, rate, dt) = (3.0, 20.0, 1e-4, 0.1);
    let model = Model::new(&visc_params(mu, Some(mu / tm)));
    let target = 2.0 * mu * rate;
    let steps = (6.0 * tm / dt) as usize;
    let mut worst: f64 = 0.0;
    let mut at_tm = 0.0;
    let mut at_end = 0.0;
    run_history(
        &model,
        &reference,
        &pt.faces,
        &pt.x0,
        dt,
        steps,
        |s| pt.stretched((rate * s as f64 * dt).exp(), 1.0),
        |s, _, v, _| {
            let t = s as f64 * dt;
            let lam = (rate * t).exp();
            let (t1, t2) = pt.tensions(v, lam, 1.0);
            let exact = lam * target * ((-rate * t).exp() - (-t / tm).exp()) / (1.0 - rate * tm);
            worst = worst.max((t1 - exact).abs() / target);
            // transverse: C⁻¹ĊC⁻¹ has no yy part, so no transverse viscous tension
            assert!(t2.abs() < 1e-9 * target, "{t2}");
            if s == (tm / dt).round() as usize {
                at_tm = t1 / target;
            }
            at_end = t1 / target;
        },
    );
    assert!(
        worst < 1e-5,
        "max deviation from the exact solution {worst:e}"
    );
    assert!(
        (at_tm - (1.0 - (-1f64).exp())).abs() < 5e-3,
        "σ(t_M)/2μe = {at_tm}"
    );
    assert!((at_end - 1.0).abs() < 5e-3, "σ(6 t_M)/2μe = {at_end}");
}

fn wobble(x0: &[V3], s: usize, dt: f64) -> Vec<V3> {
    // a non-rigid, time-dependent deformation: stretch, shear, and a twist
    let t = s as f64 * dt;
    let a = 0.15 * (0.2 * t).sin();
    let b = 0.1 * (0.13 * t).sin();
    x0.iter()
        .map(|v| {
            [
                v[0] * (1.0 + a) + b * v[2],
                v[1] * (1.0 - 0.5 * a) + 0.05 * a * v[0] * v[2],
                v[2] / (1.0 + 0.5 * a),
            ]
        })
        .collect()
}

/// As E_M grows (t_M → 0) the viscous forces converge to the Kelvin–Voigt ones, at first order
/// in t_M; net force and torque of the viscous forces vanish.
#[test]
fn membrane_viscosity_converges_to_kelvin_voigt() {
    let m = Mesh::icosphere(4, 3.0, [0.0; 3]).unwrap();
    let reference = Reference::new(&m.vertices, &m.faces);
    let (mu, dt, steps) = (1.5, 0.01, 1500);
    let last = |e_m: Option<f64>| {
        let model = Model::new(&visc_params(mu, e_m));
        let mut out = Vec::new();
        run_history(
            &model,
            &reference,
            &m.faces,
            &m.vertices,
            dt,
            steps,
            |s| wobble(&m.vertices, s, dt),
            |s, x, v, _| {
                if s == steps {
                    out = v.to_vec();
                    let (nf, nt) = net_force_torque(x, v);
                    let vmax = max_abs(v);
                    assert!(norm3(nf) < 1e-12 * vmax * x.len() as f64);
                    assert!(norm3(nt) < 1e-12 * 5.0 * vmax * x.len() as f64);
                }
            },
        );
        out
    };
    let kv = last(None);
    let scale = max_abs(&kv);
    assert!(scale > 1e-4);
    let mut errs = Vec::new();
    for tm in [0.8, 0.4, 0.2, 0.1, 0.05] {
        let v = last(Some(mu / tm));
        let err = v
            .iter()
            .zip(&kv)
            .map(|(a, b)| norm3(sub3(*a, *b)))
            .fold(0.0, f64::max)
            / scale;
        errs.push(err);
    }
    for w in errs.windows(2) {
        let ratio = w[0] / w[1];
        assert!(
            ratio > 1.7 && ratio < 2.3,
            "errors {errs:?}: not first order in t_M"
        );
    }
    assert!(errs[4] < 0.02, "{errs:?}");
}

/// Kelvin–Voigt limit: the dissipation rate −Σ φ_i·u_i of the viscous forces equals
/// Σ_f A_f 2μ_m e:e, with e the surface rate of strain of the linear velocity interpolant on
/// each triangle, computed independently in 3D (e = ½ P (∇u + ∇uᵀ) P, P = 1 − n n).
#[test]
fn membrane_kelvin_voigt_dissipation_equals_two_mu_e_e() {
    let (m, x0) = perturbed_sphere(4, 5.0, [1.0, 0.0, -2.0], 0.01, 21);
    let reference = Reference::new(&m.vertices, &m.faces);
    let mu = 0.8;
    let model = Model::new(&visc_params(mu, None));
    let u: Vec<V3> = x0
        .iter()
        .map(|p| {
            [
                0.3 * p[2] + 0.1 * p[0],
                -0.05 * p[1] * p[0] * 0.1,
                0.02 * p[0] - 0.07 * p[2],
            ]
        })
        .collect();
    let dt = 1e-6;
    // move from x0 − u dt/2 to x0 + u dt/2, so that the mid-step geometry is x0
    let xa: Vec<V3> = x0
        .iter()
        .zip(&u)
        .map(|(x, v)| sub3(*x, scale3(*v, 0.5 * dt)))
        .collect();
    let xb: Vec<V3> = x0
        .iter()
        .zip(&u)
        .map(|(x, v)| add3(*x, scale3(*v, 0.5 * dt)))
        .collect();
    let mut power = 0.0;
    run_history(
        &model,
        &reference,
        &m.faces,
        &xa,
        dt,
        1,
        |_| xb.clone(),
        |_, _, v, _| {
            power = -v.iter().zip(&u).map(|(f, w)| dot(*f, *w)).sum::<f64>();
        },
    );
    let mut diss = 0.0;
    for f in &m.faces {
        let [i, j, k] = f.map(|i| i as usize);
        let (d1, d2) = (sub3(x0[j], x0[i]), sub3(x0[k], x0[i]));
        let nv = cross(d1, d2);
        let a2 = norm3(nv);
        let n = scale3(nv, 1.0 / a2);
        let g1 = scale3(cross(d2, n), 1.0 / a2);
        let g2 = scale3(cross(n, d1), 1.0 / a2);
        let (du1, du2) = (sub3(u[j], u[i]), sub3(u[k], u[i]));
        let mut l = [[0.0; 3]; 3];
        for a in 0..3 {
            for b in 0..3 {
                l[a][b] = du1[a] * g1[b] + du2[a] * g2[b];
            }
        }
        let p = |a: usize, b: usize| (if a == b { 1.0 } else { 0.0 }) - n[a] * n[b];
        let mut e = [[0.0; 3]; 3];
        for a in 0..3 {
            for b in 0..3 {
                for c in 0..3 {
                    for d in 0..3 {
                        e[a][b] += 0.5 * p(a, c) * (l[c][d] + l[d][c]) * p(d, b);
                    }
                }
            }
        }
        let ee: f64 = (0..3)
            .flat_map(|a| (0..3).map(move |b| (a, b)))
            .map(|(a, b)| e[a][b] * e[a][b])
            .sum();
        diss += 0.5 * a2 * 2.0 * mu * ee;
    }
    assert!(diss > 0.0);
    assert!(
        (power - diss).abs() < 1e-6 * diss,
        "power {power} vs ∫2μ e:e {diss}"
    );
}

/// Volume penalty through the container: φ = −∂W_V/∂x by central differences (the elastic
/// law is switched off by a vanishing deformation: we compare against W_total including it).
#[test]
fn membrane_volume_force_matches_finite_differences() {
    let p = MembraneParams {
        k_v: 2.0,
        ..MembraneParams::skalak(1e-3, 1e-3)
    };
    let mut caps = Capsules::new(p).unwrap();
    let t = caps
        .add_template(Mesh::icosphere(3, 4.0, [0.0; 3]).unwrap())
        .unwrap();
    // uniform inflation: only the volume term and the (isotropic) elastic term act
    let x: Vec<V3> = caps
        .template(t)
        .mesh
        .vertices
        .iter()
        .map(|v| add3(scale3(*v, 1.03), [0.2, 0.1, 0.4]))
        .collect();
    caps.add_capsule_with_positions(t, x.clone()).unwrap();
    caps.compute_forces(1.0);
    let f = caps.elastic_forces().to_vec();
    let s = caps.stats()[0];
    assert!(
        s.volume_energy > 10.0 * s.elastic_energy,
        "volume term must dominate"
    );
    let fmax = max_abs(&f);
    let h = 1e-5;
    let model = caps.model().clone();
    let tpl = caps.template(t).clone();
    let mut y = x.clone();
    let mut worst: f64 = 0.0;
    for i in 0..x.len() {
        for d in 0..3 {
            y[i][d] = x[i][d] + h;
            let ep = capsule_energy(&model, &tpl.reference, &tpl.mesh.faces, &y);
            y[i][d] = x[i][d] - h;
            let em = capsule_energy(&model, &tpl.reference, &tpl.mesh.faces, &y);
            y[i][d] = x[i][d];
            worst = worst.max((-(ep - em) / (2.0 * h) - f[i][d]).abs() / fmax);
        }
    }
    assert!(worst < 1e-6, "{worst:e}");
    assert!((s.volume / tpl.reference.volume0 - 1.03f64.powi(3)).abs() < 1e-12);
}

/// Shape analysis through the container on an exact ellipsoid mesh rotated in the xz-plane.
#[test]
fn membrane_container_shapes_of_rotated_ellipsoid() {
    let mut caps = Capsules::new(MembraneParams::skalak(0.01, 0.01)).unwrap();
    let t = caps
        .add_template(Mesh::icosphere(11, 1.0, [0.0; 3]).unwrap())
        .unwrap();
    let (abc, th) = ([11.0, 8.0, 6.0], 35f64.to_radians());
    let (sn, c) = th.sin_cos();
    let x: Vec<V3> = caps
        .template(t)
        .mesh
        .vertices
        .iter()
        .map(|v| {
            let p = [v[0] * abc[0], v[1] * abc[1], v[2] * abc[2]];
            [
                c * p[0] - sn * p[2] + 30.0,
                p[1] + 5.0,
                sn * p[0] + c * p[2] + 20.0,
            ]
        })
        .collect();
    caps.add_capsule(t, [0.0; 3]).unwrap();
    caps.add_capsule_with_positions(t, x).unwrap();
    let shapes = caps.shapes();
    assert!(shapes[0].deformation < 1e-12);
    let s = shapes[1];
    for k in 0..3 {
        assert!((s.radii[k] / abc[k] - 1.0).abs() < 5e-3, "{:?}", s.radii);
    }
    assert!((s.inclination - th).abs().to_degrees() < 0.2);
    assert!((s.deformation - 5.0 / 17.0).abs() < 1e-9);
    assert!(norm3(sub3(s.centroid, [30.0, 5.0, 20.0])) < 1e-9);
}

fn deformed_suspension(threads: usize) -> (Vec<V3>, Vec<V3>, Vec<f64>, Vec<f64>) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let p = MembraneParams {
            mu_m: 0.7,
            e_m: Some(0.1),
            k_v: 0.2,
            k_area: 0.05,
            ..MembraneParams::skalak(0.05, 0.05)
        };
        let mut caps = Capsules::new(p).unwrap();
        let t0 = caps
            .add_template(Mesh::icosphere(4, 4.0, [0.0; 3]).unwrap())
            .unwrap();
        let t1 = caps
            .add_template(Mesh::icosphere(3, 3.0, [0.0; 3]).unwrap())
            .unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(2024);
        for c in 0..9 {
            let t = if c % 3 == 0 { t1 } else { t0 };
            let shift = [10.0 * c as f64, 0.5 * c as f64, -3.0];
            let x: Vec<V3> = caps
                .template(t)
                .mesh
                .vertices
                .iter()
                .map(|v| {
                    add3(
                        add3(*v, shift),
                        [
                            rng.random_range(-0.1..0.1),
                            rng.random_range(-0.1..0.1),
                            rng.random_range(-0.1..0.1),
                        ],
                    )
                })
                .collect();
            caps.add_capsule_with_positions(t, x).unwrap();
        }
        for s in 0..5 {
            caps.compute_forces(1.0);
            let (e, v) = (
                caps.elastic_forces().to_vec(),
                caps.viscous_forces().to_vec(),
            );
            for (i, x) in caps.positions_mut().iter_mut().enumerate() {
                x[0] += 0.01 * e[i][0] + 0.003 * ((i + s) as f64).sin();
                x[2] += 0.01 * v[i][2] + 0.002 * x[0].cos();
            }
        }
        caps.compute_forces(1.0);
        let shapes: Vec<f64> = caps
            .shapes()
            .iter()
            .flat_map(|s| s.radii.into_iter().chain([s.inclination]))
            .collect();
        (
            caps.elastic_forces().to_vec(),
            caps.viscous_forces().to_vec(),
            caps.export_viscous_state(),
            shapes,
        )
    })
}

#[test]
fn membrane_forces_bitwise_independent_of_thread_count() {
    let a = deformed_suspension(1);
    let b = deformed_suspension(2);
    let bits = |v: &[V3]| v.iter().flatten().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert!(max_abs(&a.1) > 0.0);
    assert_eq!(bits(&a.0), bits(&b.0));
    assert_eq!(bits(&a.1), bits(&b.1));
    assert_eq!(
        a.2.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
        b.2.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
    );
    assert_eq!(
        a.3.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
        b.3.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
    );
}

/// Checkpoint round trip of the Maxwell state: continuing from an imported state gives the
/// same forces as continuing without interruption.
#[test]
fn membrane_viscous_state_checkpoint_round_trip() {
    let p = visc_params(1.0, Some(0.2));
    let mk = || {
        let mut c = Capsules::new(p).unwrap();
        let t = c
            .add_template(Mesh::icosphere(3, 3.0, [0.0; 3]).unwrap())
            .unwrap();
        c.add_capsule(t, [1.0, 2.0, 3.0]).unwrap();
        c
    };
    let mut a = mk();
    let x0 = a.positions().to_vec();
    for s in 1..=10 {
        a.positions_mut().copy_from_slice(&wobble(&x0, s, 1.0));
        a.compute_forces(1.0);
    }
    let saved = a.export_viscous_state();
    let mut b = mk();
    b.import_viscous_state(&saved).unwrap();
    for s in 11..=13 {
        a.positions_mut().copy_from_slice(&wobble(&x0, s, 1.0));
        b.positions_mut().copy_from_slice(&wobble(&x0, s, 1.0));
        a.compute_forces(1.0);
        b.compute_forces(1.0);
    }
    assert_eq!(a.viscous_forces(), b.viscous_forces());
    assert!(max_abs(a.viscous_forces()) > 0.0);
    assert!(b.import_viscous_state(&saved[1..]).is_err());
}

/// Writing a mesh file and reading it back (scaled) round-trips; open and misoriented meshes
/// are rejected with the right error through the scaled reader and the container.
#[test]
fn membrane_mesh_file_round_trip_and_rejection() {
    let dir = std::env::temp_dir().join(format!("capsflow-membrane-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let m = Mesh::icosphere(5, 8.0, [1.0, 2.0, 3.0]).unwrap();
    for ext in ["off", "obj"] {
        let path = dir.join(format!("sphere.{ext}"));
        write_mesh(&m, &path).unwrap();
        assert_eq!(read_mesh(&path).unwrap(), m);
        let s = read_mesh_scaled(&path, 4.0, [0.0; 3]).unwrap();
        assert!((s.equivalent_radius() - 4.0).abs() < 1e-12);
        assert_eq!(s.faces, m.faces);
    }
    let mut open = m.clone();
    open.faces.truncate(open.faces.len() - 3);
    let path = dir.join("open.off");
    write_mesh(&open, &path).unwrap();
    let err = read_mesh_scaled(&path, 4.0, [0.0; 3]).unwrap_err();
    assert!(err.to_string().contains("open"), "{err}");
    let mut flipped = m.clone();
    flipped.faces[10].swap(0, 1);
    let mut caps = Capsules::new(MembraneParams::skalak(1.0, 1.0)).unwrap();
    let err = caps.add_template(flipped).unwrap_err();
    assert!(err.to_string().contains("inconsistently oriented"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn membrane_examples_rbc_mesh_reads_and_validates() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/examples/meshes/rbc_biconcave.off"
    );
    let m = read_mesh_scaled(path, 4.0, [0.0; 3]).unwrap();
    m.validate().unwrap();
    let mut caps = Capsules::new(MembraneParams::skalak(1.0, 1.0)).unwrap();
    let t = caps.add_template(m).unwrap();
    caps.add_capsule(t, [0.0; 3]).unwrap();
    caps.compute_forces(1.0);
    assert!(max_abs(caps.elastic_forces()) < 1e-12);
    // a biconcave disc: one short axis, two equal long ones
    let s = caps.shapes()[0];
    assert!((s.radii[0] - s.radii[1]).abs() < 1e-6 * s.radii[0]);
    assert!(s.radii[2] < 0.6 * s.radii[0]);
}

#[test]
fn membrane_invalid_parameters_rejected() {
    assert!(Capsules::new(MembraneParams::skalak(0.0, 1.0)).is_err());
    assert!(Capsules::new(MembraneParams {
        mu_m: -1.0,
        ..MembraneParams::skalak(1.0, 1.0)
    })
    .is_err());
    assert!(Capsules::new(MembraneParams {
        e_m: Some(0.0),
        ..MembraneParams::skalak(1.0, 1.0)
    })
    .is_err());
    assert!(Capsules::new(MembraneParams {
        k_v: f64::NAN,
        ..MembraneParams::skalak(1.0, 1.0)
    })
    .is_err());
}

/// The 8-face SoA force loop (with the padded last block: 180 faces = 22.5 blocks) gives
/// bitwise the forces of a plain face-by-face loop over the scalar routines, and a custom law
/// (scalar `response` lane by lane) gives bitwise the built-in law's lane result.
#[test]
fn membrane_lane_kernel_equals_scalar_face_loop() {
    use capsflow::membrane::law::{cauchy_green, deformation_gradient, pk1};
    use capsflow::membrane::{pk1_to_nodal_forces, ElasticLaw, Law, Skalak};
    let (m, x) = perturbed_sphere(3, 2.0, [0.5, 0.0, -1.0], 0.05, 17);
    assert_eq!(m.faces.len() % 8, 4);
    let reference = Reference::new(&m.vertices, &m.faces);
    let sk = Skalak {
        k_s: 0.3,
        k_alpha: 0.9,
    };
    let model = Model::new(&MembraneParams::skalak(0.3, 0.9));
    let f = elastic_only(&model, &reference, &m.faces, &x);
    let mut naive = vec![[0.0; 3]; x.len()];
    for (face, r) in m.faces.iter().zip(&reference.faces) {
        let xc = face.map(|i| x[i as usize]);
        let fg = deformation_gradient(&xc, r);
        let phi = pk1_to_nodal_forces(&pk1(&fg, sk.response(cauchy_green(&fg)).s), r);
        for k in 0..3 {
            for d in 0..3 {
                naive[face[k] as usize][d] += phi[k][d];
            }
        }
    }
    assert_eq!(f, naive);
    let custom = Model {
        law: Law::Custom(std::sync::Arc::new(sk)),
        ..model.clone()
    };
    assert_eq!(elastic_only(&custom, &reference, &m.faces, &x), f);
}

/// Per-face output fields on a biaxially stretched flat patch: invariants, J, energy density
/// and the elastic Cauchy tension equal the analytic values; the viscous fields are zero for a
/// fresh history.
#[test]
fn membrane_face_fields_on_stretched_patch() {
    use capsflow::membrane::capsule_face_fields;
    let pt = patch(3, 2, 1.0, 1.0);
    let reference = Reference::new(&pt.x0, &pt.faces);
    let (k_s, c) = (0.4, 2.0);
    let model = Model::new(&MembraneParams::skalak(k_s, c * k_s));
    let (l1, l2) = (1.3, 0.8);
    let x = pt.stretched(l1, l2);
    let states = vec![MaxwellState::at_rest(Sym2::IDENTITY); pt.faces.len()];
    let (t1, t2) = analytic_tensions(LawKind::Skalak, k_s, c, l1, l2);
    let (i1, i2) = (l1 * l1 + l2 * l2 - 2.0, l1 * l1 * l2 * l2 - 1.0);
    let w = k_s / 12.0 * (i1 * i1 + 2.0 * i1 - 2.0 * i2) + c * k_s / 12.0 * i2 * i2;
    for f in capsule_face_fields(&model, &reference, &pt.faces, &x, &states) {
        assert!((f.i1 - i1).abs() < 1e-13 && (f.i2 - i2).abs() < 1e-13);
        assert!((f.j - l1 * l2).abs() < 1e-13);
        assert!((f.w - w).abs() < 1e-13);
        let t = f.elastic_tension;
        assert!(
            (t[0] - t1).abs() < 1e-12 && (t[1] - t2).abs() < 1e-12,
            "{t:?}"
        );
        assert!(t[2].abs() < 1e-14 && t[3].abs() < 1e-12 && t[4].abs() < 1e-14);
        assert!(f.viscous_tension.iter().all(|v| *v == 0.0));
    }
}

/// Capsules moved between containers as parts (what migration between ranks does): dropping
/// one from the middle with `retain` and appending parts keeps every other capsule's data, and
/// the next force pass of each capsule is bitwise what it is in the original container.
#[test]
fn capsules_moved_as_parts_keep_their_state_and_forces() {
    let p = MembraneParams {
        mu_m: 0.5,
        e_m: Some(0.05),
        ..MembraneParams::skalak(1e-2, 1e-2)
    };
    let mut caps = Capsules::new(p).unwrap();
    // Two templates of different sizes, so that offsets differ between capsules.
    let small = caps
        .add_template(Mesh::icosphere(2, 3.0, [0.0; 3]).unwrap())
        .unwrap();
    let big = caps
        .add_template(Mesh::icosphere(3, 4.0, [0.0; 3]).unwrap())
        .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    for (k, t) in [small, big, small, big].into_iter().enumerate() {
        let x: Vec<V3> = caps
            .template(t)
            .mesh
            .vertices
            .iter()
            .map(|v| {
                let j = [0, 1, 2].map(|_| 0.05 * (rng.random::<f64>() - 0.5));
                add3(add3(*v, [10.0 * k as f64, 0.0, 0.0]), j)
            })
            .collect();
        caps.add_capsule_with_positions(t, x).unwrap();
    }
    // Some viscous history, then move the nodes so the next pass has work to do.
    for _ in 0..3 {
        caps.compute_forces(1.0);
        for x in caps.positions_mut() {
            x[0] *= 1.001;
        }
    }
    let parts: Vec<_> = (0..4).map(|c| caps.part(c)).collect();
    let mut moved = caps.clone();
    moved.retain(&[true, false, true, false]);
    assert_eq!(moved.len(), 2);
    assert_eq!(
        (moved.part(0), moved.part(1)),
        (parts[0].clone(), parts[2].clone())
    );
    moved.push_part(parts[3].clone()).unwrap();
    moved.push_part(parts[1].clone()).unwrap();
    let rebuilt = caps
        .with_parts(vec![
            parts[0].clone(),
            parts[2].clone(),
            parts[3].clone(),
            parts[1].clone(),
        ])
        .unwrap();
    caps.compute_forces(1.0);
    for mut c in [moved, rebuilt] {
        c.compute_forces(1.0);
        for (k, orig) in [0, 2, 3, 1].into_iter().enumerate() {
            assert_eq!(c.part(k), caps.part(orig), "capsule {orig} at {k}");
        }
    }
    // A part of the wrong size is refused.
    let mut bad = parts[1].clone();
    bad.template = small;
    assert!(caps.clone().push_part(bad).is_err());
}
