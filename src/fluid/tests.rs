//! Exact-solution and conservation tests of the fluid core (DESIGN.md §2).

use super::*;

fn walls(uw: f64) -> ZBoundary {
    ZBoundary::Walls {
        bottom: [-uw, 0.0, 0.0],
        top: [uw, 0.0, 0.0],
    }
}

/// Mean u_x over each z-plane.
fn profile<S: Storage>(fl: &Fluid<S>) -> Vec<f64> {
    let [nx, ny, nz] = fl.size();
    (0..nz)
        .map(|z| {
            let mut s = 0.0;
            for y in 0..ny {
                for x in 0..nx {
                    s += fl.velocity(fl.index(x, y, z))[0];
                }
            }
            s / (nx * ny) as f64
        })
        .collect()
}

/// Runs until the profile changes by less than `tol` over 100 steps (or `max` steps).
fn run_to_steady<S: Storage>(fl: &mut Fluid<S>, tol: f64, max: usize) {
    let mut prev = profile(fl);
    for _ in 0..max / 100 {
        for _ in 0..100 {
            fl.step();
        }
        let p = profile(fl);
        let d = p
            .iter()
            .zip(&prev)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        prev = p;
        if d < tol {
            return;
        }
    }
}

fn couette_error<S: Storage>(fl: &Fluid<S>, shear: f64) -> f64 {
    let nz = fl.size()[2];
    let uw = shear * nz as f64 / 2.0;
    let zmid = 0.5 * (nz as f64 - 1.0);
    // Every cell, not only the plane means.
    let mut err = 0.0f64;
    for idx in 0..fl.cells() {
        let z = idx / (fl.size()[0] * fl.size()[1]);
        let u = fl.velocity(idx);
        let exact = shear * (z as f64 - zmid);
        err = err
            .max((u[0] - exact).abs())
            .max(u[1].abs())
            .max(u[2].abs());
    }
    err / uw
}

#[test]
fn couette_from_rest_converges_to_the_exact_linear_profile() {
    // Non-cubic box; every τ of the issue. Tolerance 1e-10 of U_w: the scheme is exact for a
    // linear profile, so only round-off and the remaining transient (run until < 1e-15) remain.
    for &tau in &[0.6, 1.0, 2.0] {
        let size = [5, 3, 12];
        let uw = 0.01;
        let shear = 2.0 * uw / size[2] as f64;
        let mut fl = Fluid::<f64>::new(size, tau, walls(uw));
        run_to_steady(&mut fl, 1e-16, 200_000);
        let err = couette_error(&fl, shear);
        eprintln!("Couette from rest, tau {tau}: max relative error {err:e}");
        assert!(err < 1e-10, "tau {tau}: relative error {err:e}");
        let mu = (tau - 0.5) / 3.0;
        let (top, bottom) = fl.wall_shear_stress();
        for s in [top, bottom] {
            assert!(
                (s / (mu * shear) - 1.0).abs() < 1e-10,
                "tau {tau}: wall stress {s} vs {}",
                mu * shear
            );
        }
    }
}

#[test]
fn couette_initial_state_is_already_steady() {
    let size = [4, 4, 10];
    let uw = 1e-3;
    let shear = 2.0 * uw / 10.0;
    let mut fl = Fluid::<f64>::new(size, 0.8, walls(uw));
    fl.init_couette(shear);
    for _ in 0..500 {
        fl.step();
    }
    let err = couette_error(&fl, shear);
    assert!(err < 1e-12, "initial Couette drifted by {err:e}");
}

/// Steady body-force driven channel flow between walls at rest: (measured, exact) profiles.
fn poiseuille<S: Storage>(tau: f64, g: f64, nz: usize, tol: f64) -> (Vec<f64>, Vec<f64>) {
    let mut fl = Fluid::<S>::new([2, 2, nz], tau, walls(0.0));
    fl.force.set_uniform(Some([g, 0.0, 0.0]));
    run_to_steady(&mut fl, tol, 400_000);
    let nu = (tau - 0.5) / 3.0;
    let h = nz as f64;
    // Walls at z = −½ and z = Nz − ½.
    let exact = (0..nz)
        .map(|z| g / (2.0 * nu) * (z as f64 + 0.5) * (h - 0.5 - z as f64))
        .collect();
    (profile(&fl), exact)
}

/// Largest |measured − exact| relative to the largest exact value.
fn max_rel_error(u: &[f64], exact: &[f64]) -> f64 {
    let umax = exact.iter().cloned().fold(0.0, f64::max);
    u.iter()
        .zip(exact)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max)
        / umax
}

#[test]
fn poiseuille_is_exact_at_the_magic_relaxation_time() {
    let tau = 0.5 + (3.0f64 / 16.0).sqrt();
    let (u, exact) = poiseuille::<f64>(tau, 1e-6, 16, 1e-17);
    let err = max_rel_error(&u, &exact);
    eprintln!("Poiseuille at the magic tau: max relative error {err:e}");
    assert!(err < 1e-8, "relative error {err:e}");
}

#[test]
fn poiseuille_away_from_the_magic_tau_shows_the_known_bounce_back_slip() {
    // BGK with half-way bounce-back gives the exact parabola plus a uniform slip
    // u_s = g (16Λ − 3)/(24 ν), Λ = (τ − ½)² (zero at Λ = 3/16). Checked at three τ.
    for tau in [0.8, 1.0, 1.5] {
        check_slip(tau);
    }
}

fn check_slip(tau: f64) {
    let g = 1e-6;
    let (u, exact) = poiseuille::<f64>(tau, g, 16, 1e-17);
    let diffs: Vec<f64> = u.iter().zip(&exact).map(|(a, b)| a - b).collect();
    let mean = diffs.iter().sum::<f64>() / diffs.len() as f64;
    let spread = diffs.iter().map(|d| (d - mean).abs()).fold(0.0, f64::max);
    let umax = exact.iter().cloned().fold(0.0, f64::max);
    assert!(
        spread < 1e-8 * umax,
        "tau {tau}: error is not a uniform slip: spread {spread:e}"
    );
    let expect = slip_velocity(tau, g);
    assert!(
        (mean / expect - 1.0).abs() < 1e-6,
        "tau {tau}: slip {mean:e}, expected {expect:e}"
    );
}

/// Slip of the BGK half-way bounce-back in body-force driven channel flow.
fn slip_velocity(tau: f64, g: f64) -> f64 {
    let lambda = (tau - 0.5) * (tau - 0.5);
    let nu = (tau - 0.5) / 3.0;
    g * (16.0 * lambda - 3.0) / (24.0 * nu)
}

#[test]
fn shear_wave_decays_at_the_lattice_viscosity() {
    // u_x = A sin(k z) in a fully periodic box decays as exp(−ν k² t). L = 64 keeps the
    // O(k²) dispersion of the scheme well below the 0.5 % tolerance of the issue.
    let l = 64usize;
    let k = 2.0 * std::f64::consts::PI / l as f64;
    for &tau in &[0.6, 1.0, 1.5] {
        let nu = (tau - 0.5) / 3.0;
        let mut fl = Fluid::<f64>::new([1, 1, l], tau, ZBoundary::Periodic);
        let amp = 1e-3;
        for z in 0..l {
            // Equilibrium plus the first-order non-equilibrium part of the wave.
            let zf = z as f64;
            let mut f = lattice::equilibrium_shifted(0.0, [amp * (k * zf).sin(), 0.0, 0.0]);
            let dudz = amp * k * (k * zf).cos();
            for i in 0..Q {
                f[i] += (1.0 - 1.0 / tau) * (-3.0 * tau * W[i] * dudz * CF[i][0] * CF[i][2]);
            }
            fl.set_populations(z, &f);
        }
        let project = |fl: &Fluid<f64>| -> f64 {
            (0..l)
                .map(|z| fl.velocity(z)[0] * (k * z as f64).sin())
                .sum::<f64>()
                * 2.0
                / l as f64
        };
        let t0 = 50;
        let t1 = 50 + (0.7 / (nu * k * k)) as usize;
        for _ in 0..t0 {
            fl.step();
        }
        let a0 = project(&fl);
        for _ in t0..t1 {
            fl.step();
        }
        let a1 = project(&fl);
        let nu_measured = (a0 / a1).ln() / (k * k * (t1 - t0) as f64);
        let rel = nu_measured / nu - 1.0;
        eprintln!("shear wave, tau {tau}: nu relative error {rel:e}");
        assert!(
            rel.abs() < 5e-3,
            "tau {tau}: nu {nu_measured} vs {nu} ({:.3} %)",
            100.0 * rel
        );
    }
}

#[test]
fn uniform_force_adds_exactly_f_per_cell_per_step() {
    let size = [6, 5, 4];
    let g = [1e-5, -2e-6, 3e-6];
    let mut fl = Fluid::<f64>::new(size, 0.9, ZBoundary::Periodic);
    fl.force.set_uniform(Some(g));
    let n = (size[0] * size[1] * size[2]) as f64;
    let m0 = fl.mass();
    let mut p_prev = fl.momentum();
    for step in 0..200 {
        fl.step();
        let p = fl.momentum();
        for a in 0..3 {
            let dp = p[a] - p_prev[a];
            assert!(
                (dp - n * g[a]).abs() < 1e-14,
                "step {step} axis {a}: dp {dp:e} vs {:e}",
                n * g[a]
            );
        }
        p_prev = p;
    }
    assert!((fl.mass() - m0).abs() < 1e-12 * m0);
}

/// A Couette flow with a localised, time-dependent force blob: mass is conserved to round-off
/// and, every step, the momentum change equals the applied force minus what the walls took.
#[test]
fn mass_and_momentum_balance_with_walls_and_forces() {
    let size = [6, 5, 8];
    let uw = 0.01;
    let mut fl = Fluid::<f64>::new(size, 0.7, walls(uw));
    fl.init_couette(2.0 * uw / size[2] as f64);
    let m0 = fl.mass();
    let mut p_prev = fl.momentum();
    for step in 0..10_000 {
        fl.force.clear();
        let phase = step as f64 * 0.01;
        for (k, (x, y, z)) in [(1, 1, 0), (2, 3, 4), (5, 4, 7), (0, 2, 3)]
            .into_iter()
            .enumerate()
        {
            let idx = fl.index(x, y, z);
            let a = 1e-5 * (phase + k as f64).sin();
            fl.force.add(idx, [a, -0.5 * a, 0.3 * a]);
        }
        let applied = fl.force.total();
        fl.step();
        let p = fl.momentum();
        let ex = fl.wall_exchange();
        for a in 0..3 {
            let expect = applied[a] - ex.bottom[a] - ex.top[a];
            let dp = p[a] - p_prev[a];
            assert!(
                (dp - expect).abs() < 1e-13,
                "step {step} axis {a}: {dp:e} vs {expect:e}"
            );
        }
        p_prev = p;
    }
    let drift = (fl.mass() - m0).abs() / m0;
    assert!(drift < 1e-13, "mass drift {drift:e} over 10⁴ steps");
}

#[test]
fn f32_storage_passes_couette_and_poiseuille_at_paper_velocities() {
    // U_w = 1e-3 as in the paper. Measured: 3.4e-7 of U_w (Couette), 3.2e-6 of u_max
    // (Poiseuille, whose steady state accumulates rounding of the body-force increments).
    // Tolerance 3e-5: ten times the worst measured value, and still a 1e-8 absolute velocity.
    let size = [4, 3, 16];
    let uw = 1e-3;
    let shear = 2.0 * uw / size[2] as f64;
    let mut fl = Fluid::<f32>::new(size, 1.0, walls(uw));
    run_to_steady(&mut fl, 1e-13, 50_000);
    let err = couette_error(&fl, shear);
    assert!(err < 3e-5, "f32 Couette relative error {err:e}");

    let tau = 0.5 + (3.0f64 / 16.0).sqrt();
    let nz = 16;
    let nu = (tau - 0.5) / 3.0;
    // Body force such that u_max ≈ 1e-3.
    let g = 1e-3 * 8.0 * nu / (nz * nz) as f64;
    let (u, exact) = poiseuille::<f32>(tau, g, nz, 1e-13);
    let err = max_rel_error(&u, &exact);
    assert!(err < 3e-5, "f32 Poiseuille relative error {err:e}");
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let run = |threads: usize| -> Vec<f64> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut fl = Fluid::<f64>::new([13, 7, 9], 0.8, walls(0.02));
            fl.init_couette(2.0 * 0.02 / 9.0);
            for step in 0..50 {
                fl.force.clear();
                fl.force.add(fl.index(3, 2, step % 9), [1e-4, 2e-5, -1e-5]);
                fl.step();
            }
            let (raw, _) = fl.raw_populations();
            let mut v: Vec<f64> = raw.to_vec();
            v.push(fl.mass());
            v.extend(fl.momentum());
            v.push(fl.wall_shear_stress().0);
            v
        })
    };
    let a = run(1);
    let b = run(2);
    assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
}

/// The vectorised row kernel (rows of ≥ 16 cells away from the walls; first, interior and
/// last blocks, padding lanes) against the exact Couette profile, in both precisions, and its
/// mass/momentum balance with an odd row length.
#[test]
fn vectorised_rows_are_exact_too() {
    for nx in [40usize, 37] {
        let size = [nx, 3, 12];
        let uw = 1e-3;
        let shear = 2.0 * uw / size[2] as f64;
        let mut fl = Fluid::<f64>::new(size, 0.8, walls(uw));
        run_to_steady(&mut fl, 1e-17, 100_000);
        let err = couette_error(&fl, shear);
        assert!(err < 1e-10, "f64 nx = {nx}: {err:e}");
        let mut fl = Fluid::<f32>::new(size, 0.8, walls(uw));
        run_to_steady(&mut fl, 1e-13, 100_000);
        let err = couette_error(&fl, shear);
        eprintln!("vectorised f32 rows (f32 arithmetic), nx = {nx}: Couette error {err:e}");
        assert!(err < 3e-5, "f32 nx = {nx}: {err:e}");
    }
    // Forced f32 rows (f32 arithmetic): Poiseuille at the magic τ, u_max ≈ 1e-3.
    let tau = 0.5 + (3.0f64 / 16.0).sqrt();
    let nz = 16;
    let nu = (tau - 0.5) / 3.0;
    let g = 1e-3 * 8.0 * nu / (nz * nz) as f64;
    let mut fl = Fluid::<f32>::new([32, 2, nz], tau, walls(0.0));
    fl.force.set_uniform(Some([g, 0.0, 0.0]));
    run_to_steady(&mut fl, 1e-13, 100_000);
    let h = nz as f64;
    let exact: Vec<f64> = (0..nz)
        .map(|z| g / (2.0 * nu) * (z as f64 + 0.5) * (h - 0.5 - z as f64))
        .collect();
    let err = max_rel_error(&profile(&fl), &exact);
    eprintln!("vectorised f32 rows, forced (Poiseuille): error {err:e}");
    assert!(err < 3e-5, "f32 forced rows: {err:e}");

    let mut fl = Fluid::<f64>::new([37, 4, 6], 0.7, walls(0.01));
    fl.init_couette(2.0 * 0.01 / 6.0);
    let m0 = fl.mass();
    let mut p_prev = fl.momentum();
    for step in 0..300 {
        fl.force.clear();
        for x in [0usize, 15, 16, 31, 36] {
            let idx = fl.index(x, step % 4, 2 + step % 2);
            fl.force.add(idx, [1e-5, -2e-6, 4e-6]);
        }
        let applied = fl.force.total();
        fl.step();
        let p = fl.momentum();
        let ex = fl.wall_exchange();
        for a in 0..3 {
            let dp = p[a] - p_prev[a];
            let expect = applied[a] - ex.bottom[a] - ex.top[a];
            assert!((dp - expect).abs() < 1e-13, "step {step} axis {a}");
        }
        p_prev = p;
    }
    assert!(((fl.mass() - m0) / m0).abs() < 1e-13);
}

/// The velocity kept from the collision equals the one recomputed from the stored populations
/// (the same u = (Σ c f + F/2)/ρ of the step), in vectorised interior rows, wall planes and a
/// box too narrow for the vector kernel, in both precisions; rows without force fall back to
/// the recomputation.
#[test]
fn kept_step_velocity_equals_the_recomputed_one() {
    fn check<S: Storage>(size: [usize; 3], tol: f64) {
        let mut fl = Fluid::<S>::new(size, 0.8, walls(0.01));
        fl.init_couette(2.0 * 0.01 / size[2] as f64);
        fl.keep_step_velocity(true);
        let cells = fl.cells();
        for step in 0..20 {
            fl.force.clear();
            for k in 0..40 {
                let idx = (k * 7919 + step * 104_729) % cells;
                let s = 1e-4 * ((k % 5) as f64 - 2.0);
                fl.force.add(idx, [s, -0.5 * s, 0.25 * s]);
            }
            fl.step();
            let mut forced = 0;
            for idx in 0..cells {
                let (a, b) = (fl.step_velocity(idx), fl.velocity(idx));
                forced += fl.force.row_active(idx / size[0]) as usize;
                for c in 0..3 {
                    assert!(
                        (a[c] - b[c]).abs() <= tol,
                        "{} {size:?} step {step} cell {idx}: {a:?} vs {b:?}",
                        S::NAME
                    );
                }
            }
            assert!(forced > 0);
        }
    }
    check::<f64>([37, 5, 6], 1e-16);
    check::<f64>([5, 4, 7], 1e-16);
    check::<f32>([40, 4, 6], 2e-9);
}
