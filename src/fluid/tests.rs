//! Exact-solution and conservation tests of the fluid core (docs/design.md §2).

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

/// Runs until the profile changes by less than `tol` over 100 steps (or `max` steps), then one
/// step more: an odd number of steps in all, so the AA pattern is checked in its swapped layout.
fn run_to_steady<S: Storage>(fl: &mut Fluid<S>, tol: f64, max: usize) {
    run_to_steady_even(fl, tol, max);
    fl.step();
}

/// [`run_to_steady`] without the last step.
fn run_to_steady_even<S: Storage>(fl: &mut Fluid<S>, tol: f64, max: usize) {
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
    for (mode, &tau) in MODES
        .iter()
        .flat_map(|m| [0.6, 1.0, 2.0].iter().map(move |t| (*m, t)))
    {
        let size = [5, 3, 12];
        let uw = 0.01;
        let shear = 2.0 * uw / size[2] as f64;
        let mut fl = Fluid::<f64>::with_streaming(size, tau, walls(uw), mode);
        run_to_steady(&mut fl, 1e-16, 200_000);
        let err = couette_error(&fl, shear);
        eprintln!(
            "Couette from rest, {}, tau {tau}: max relative error {err:e}",
            mode.name()
        );
        assert!(err < 1e-10, "{mode:?} tau {tau}: relative error {err:e}");
        let mu = (tau - 0.5) / 3.0;
        let (top, bottom) = fl.wall_shear_stress();
        for s in [top, bottom] {
            assert!(
                (s / (mu * shear) - 1.0).abs() < 1e-10,
                "{mode:?} tau {tau}: wall stress {s} vs {}",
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
    for mode in MODES {
        let mut fl = Fluid::<f64>::with_streaming(size, 0.8, walls(uw), mode);
        fl.init_couette(shear);
        // 501: ends on an odd step, in the AA pattern's swapped layout.
        for _ in 0..501 {
            fl.step();
        }
        let err = couette_error(&fl, shear);
        assert!(err < 1e-12, "{mode:?}: initial Couette drifted by {err:e}");
    }
}

/// Steady body-force driven channel flow between walls at rest: (measured, exact) profiles.
fn poiseuille<S: Storage>(
    tau: f64,
    g: f64,
    nz: usize,
    tol: f64,
    mode: Streaming,
) -> (Vec<f64>, Vec<f64>) {
    let mut fl = Fluid::<S>::with_streaming([2, 2, nz], tau, walls(0.0), mode);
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
    for mode in MODES {
        let (u, exact) = poiseuille::<f64>(tau, 1e-6, 16, 1e-17, mode);
        let err = max_rel_error(&u, &exact);
        eprintln!(
            "Poiseuille at the magic tau, {}: max relative error {err:e}",
            mode.name()
        );
        assert!(err < 1e-8, "{mode:?}: relative error {err:e}");
    }
}

#[test]
fn poiseuille_away_from_the_magic_tau_shows_the_known_bounce_back_slip() {
    // BGK with half-way bounce-back gives the exact parabola plus a uniform slip
    // u_s = g (16Λ − 3)/(24 ν), Λ = (τ − ½)² (zero at Λ = 3/16). Checked at three τ.
    for mode in MODES {
        for tau in [0.8, 1.0, 1.5] {
            check_slip(tau, mode);
        }
    }
}

fn check_slip(tau: f64, mode: Streaming) {
    let g = 1e-6;
    let (u, exact) = poiseuille::<f64>(tau, g, 16, 1e-17, mode);
    let diffs: Vec<f64> = u.iter().zip(&exact).map(|(a, b)| a - b).collect();
    let mean = diffs.iter().sum::<f64>() / diffs.len() as f64;
    let spread = diffs.iter().map(|d| (d - mean).abs()).fold(0.0, f64::max);
    let umax = exact.iter().cloned().fold(0.0, f64::max);
    assert!(
        spread < 1e-8 * umax,
        "{mode:?} tau {tau}: error is not a uniform slip: spread {spread:e}"
    );
    let expect = slip_velocity(tau, g);
    assert!(
        (mean / expect - 1.0).abs() < 1e-6,
        "{mode:?} tau {tau}: slip {mean:e}, expected {expect:e}"
    );
}

/// The steady channel flow of [`poiseuille`] with the TRT collision, in a box `nx` wide (16:
/// the vector rows; 2: the row-block path), minus the exact parabola: (the error's mean, its
/// spread about the mean), relative to the parabola's peak.
fn trt_poiseuille_slip<S: Storage>(tau: f64, magic: f64, nx: usize, mode: Streaming) -> (f64, f64) {
    let g = 1e-6;
    let nz = 16;
    let mut fl = Fluid::<S>::with_streaming([nx, 2, nz], tau, walls(0.0), mode);
    fl.set_rates(lattice::Rates::trt(tau, magic)).unwrap();
    fl.force.set_uniform(Some([g, 0.0, 0.0]));
    let tol = if S::NAME == "f32" { 1e-13 } else { 1e-17 };
    run_to_steady(&mut fl, tol, 400_000);
    let nu = (tau - 0.5) / 3.0;
    let h = nz as f64;
    let u = profile(&fl);
    let d: Vec<f64> = (0..nz)
        .map(|z| u[z] - g / (2.0 * nu) * (z as f64 + 0.5) * (h - 0.5 - z as f64))
        .collect();
    let umax = g / (8.0 * nu) * h * h;
    let mean = d.iter().sum::<f64>() / nz as f64;
    let spread = d.iter().map(|x| (x - mean).abs()).fold(0.0, f64::max);
    (mean / umax, spread / umax)
}

#[test]
fn trt_walls_sit_where_the_magic_parameter_puts_them_at_every_tau() {
    // TRT with half-way bounce-back: the parabola plus the uniform slip
    // u_s = g (16Λ − 3)/(24 ν) at the magic parameter Λ, for every τ (Ginzburg et al. 2008).
    // Λ = 3/16: exact walls at τ = 0.6, 1 and 1.7, where BGK slips (the test above); Λ = ¼:
    // the slip of BGK at τ = 1, at every τ. Tolerances: 1e-8 of the peak (the steady state is
    // reached to 1e-17 per 100 steps), the slip to 1e-6 of itself.
    for mode in MODES {
        for nx in [2, 16] {
            for tau in [0.6, 1.0, 1.7] {
                let (mean, spread) = trt_poiseuille_slip::<f64>(tau, 3.0 / 16.0, nx, mode);
                assert!(
                    mean.abs() < 1e-8 && spread < 1e-8,
                    "{mode:?} nx {nx} tau {tau} Λ 3/16: slip {mean:e}, spread {spread:e}"
                );
                let (mean, spread) = trt_poiseuille_slip::<f64>(tau, 0.25, nx, mode);
                let nu = (tau - 0.5) / 3.0;
                let umax = 1e-6 / (8.0 * nu) * 256.0;
                let expect = 1e-6 / (24.0 * nu) / umax;
                assert!(
                    spread < 1e-8 && (mean / expect - 1.0).abs() < 1e-6,
                    "{mode:?} nx {nx} tau {tau} Λ 1/4: slip {mean:e} (expected {expect:e}), \
                     spread {spread:e}"
                );
            }
        }
    }
    // f32 storage, the paper's velocities: exact walls to f32's resolution of the peak.
    let (mean, spread) = trt_poiseuille_slip::<f32>(0.7, 3.0 / 16.0, 16, Streaming::Aa);
    assert!(
        mean.abs() < 1e-4 && spread < 1e-4,
        "f32: {mean:e}, {spread:e}"
    );
}

/// ν times the steady velocity at a local force (a 2 × 2 × 2 cell block weighted as the
/// two-point kernel weights a point between the cells, walls at rest): the self-mobility of
/// an immersed-boundary node, read back with the same weights, scaled by the viscosity.
fn local_force_response(tau: f64, rates: lattice::Rates) -> f64 {
    let size = [16, 8, 12];
    let mut fl = Fluid::<f64>::with_streaming(size, tau, walls(0.0), Streaming::Aa);
    fl.set_rates(rates).unwrap();
    let (p, w) = ([7, 3, 5], [0.3, 0.6, 0.45]);
    let cells: Vec<(usize, f64)> = (0..8)
        .map(|k| {
            let d = [k & 1, (k >> 1) & 1, (k >> 2) & 1];
            let wt: f64 = (0..3)
                .map(|a| if d[a] == 0 { 1.0 - w[a] } else { w[a] })
                .product();
            (fl.index(p[0] + d[0], p[1] + d[1], p[2] + d[2]), wt)
        })
        .collect();
    for &(idx, wt) in &cells {
        fl.force.add(idx, [1e-7 * wt, 0.0, 0.0]);
    }
    run_to_steady(&mut fl, 1e-20, 400_000);
    let nu = (tau - 0.5) / 3.0;
    nu * cells
        .iter()
        .map(|&(idx, wt)| wt * fl.velocity(idx)[0])
        .sum::<f64>()
}

#[test]
fn trt_steady_flow_at_a_local_force_does_not_depend_on_tau() {
    // At a fixed magic parameter the TRT steady state depends on τ only through ν, so ν u at
    // the force is the same at every τ; with BGK it is not (its Λ = (τ − ½)² moves with τ).
    // This is what keeps an immersed boundary's hydrodynamic size from moving with τ.
    // Measured: BGK −14.7 % at τ = 0.7 and +36.6 % at τ = 1.6 against τ = 1; TRT −0.9e-4
    // and +1.8e-4 (Guo's source, split by parity, leaves a small τ dependence where the
    // force varies from cell to cell). Bounds: TRT within 1e-3, BGK beyond 5 %.
    let taus = [0.7, 1.0, 1.6];
    let trt: Vec<f64> = taus
        .iter()
        .map(|&t| local_force_response(t, lattice::Rates::trt(t, 0.25)))
        .collect();
    let bgk: Vec<f64> = taus
        .iter()
        .map(|&t| local_force_response(t, lattice::Rates::bgk(t)))
        .collect();
    eprintln!("ν u at a local force, τ {taus:?}: TRT Λ = 1/4 {trt:?}, BGK {bgk:?}");
    // τ = 1 is the same collision both ways.
    assert!((trt[1] / bgk[1] - 1.0).abs() < 1e-12);
    for k in [0, 2] {
        let (t, b) = (trt[k] / trt[1] - 1.0, bgk[k] / bgk[1] - 1.0);
        assert!(t.abs() < 1e-3, "TRT at τ {}: {t:e} from τ = 1", taus[k]);
        assert!(
            b.abs() > 5e-2,
            "BGK at τ {}: only {b:e} from τ = 1",
            taus[k]
        );
    }
}

/// Slip of the BGK half-way bounce-back in body-force driven channel flow.
fn slip_velocity(tau: f64, g: f64) -> f64 {
    let lambda = (tau - 0.5) * (tau - 0.5);
    let nu = (tau - 0.5) / 3.0;
    g * (16.0 * lambda - 3.0) / (24.0 * nu)
}

/// The longitudinal velocity at the edge of the Brillouin zone, u_x ∝ (−1)^x, flips sign
/// every step and does not decay, at any τ and for BGK and TRT alike: streaming carries every
/// population with c_x ≠ 0 to a cell of the other parity, so j_x → −j_x exactly (momentum is
/// conserved by the collision). This is the mode that a node drag lagged by one step feeds
/// (the face mode of dense suspensions, `membrane::Capsules::two_step_mean`); the test pins
/// the premise of that explanation.
#[test]
fn the_zone_edge_longitudinal_mode_flips_every_step_without_decay() {
    let l = 4usize;
    for mode in MODES {
        for rates in [
            lattice::Rates::bgk(0.6),
            lattice::Rates::bgk(1.0),
            lattice::Rates::bgk(1.5),
            lattice::Rates::trt(0.8, 0.25),
            lattice::Rates::trt(1.0, 1.0 / 12.0),
        ] {
            let tau = 1.0 / rates.plus;
            let mut fl = Fluid::<f64>::with_streaming([l, 2, 2], tau, ZBoundary::Periodic, mode);
            fl.set_rates(rates).unwrap();
            let amp = 1e-3;
            for z in 0..2 {
                for y in 0..2 {
                    for x in 0..l {
                        let sign = if x.is_multiple_of(2) { 1.0 } else { -1.0 };
                        let f = lattice::equilibrium_shifted(0.0, [amp * sign, 0.0, 0.0]);
                        fl.set_populations(fl.index(x, y, z), &f);
                    }
                }
            }
            // the momentum's projection on (−1)^x
            let project = |fl: &Fluid<f64>| -> f64 {
                (0..fl.cells())
                    .map(|i| {
                        let x = i % l;
                        let (rho, u) = fl.density_velocity(i);
                        let sign = if x.is_multiple_of(2) { 1.0 } else { -1.0 };
                        sign * rho * u[0]
                    })
                    .sum::<f64>()
            };
            let mut p = project(&fl);
            let p0 = p;
            for step in 0..40 {
                fl.step();
                let q = project(&fl);
                assert!(
                    (q + p).abs() < 1e-12 * p0.abs(),
                    "{mode:?} {rates:?} step {step}: projection {p:e} -> {q:e}, not its negative"
                );
                p = q;
            }
            assert!(
                (p - p0).abs() < 1e-11 * p0.abs(),
                "{mode:?} {rates:?}: decayed to {p:e}"
            );
        }
    }
}

#[test]
fn shear_wave_decays_at_the_lattice_viscosity() {
    // u_x = A sin(k z) in a fully periodic box decays as exp(−ν k² t). L = 64 keeps the
    // O(k²) dispersion of the scheme well below the 0.5 % tolerance of the issue.
    let l = 64usize;
    let k = 2.0 * std::f64::consts::PI / l as f64;
    for (mode, &tau) in MODES
        .iter()
        .flat_map(|m| [0.6, 1.0, 1.5].iter().map(move |t| (*m, t)))
    {
        let nu = (tau - 0.5) / 3.0;
        let mut fl = Fluid::<f64>::with_streaming([1, 1, l], tau, ZBoundary::Periodic, mode);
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
        // t0 even, t1 − t0 odd: the AA pattern is projected in both layouts.
        let t0 = 50;
        let t1 = 50 + ((0.7 / (nu * k * k)) as usize | 1);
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
        eprintln!(
            "shear wave, {}, tau {tau}: nu relative error {rel:e}",
            mode.name()
        );
        assert!(
            rel.abs() < 5e-3,
            "{mode:?} tau {tau}: nu {nu_measured} vs {nu} ({:.3} %)",
            100.0 * rel
        );
    }
}

#[test]
fn uniform_force_adds_exactly_f_per_cell_per_step() {
    // [6, 5, 4]: row-block path; [20, 5, 4]: vector rows (with wrap and padding lanes).
    for (mode, size) in MODES
        .iter()
        .flat_map(|m| [[6, 5, 4], [20, 5, 4]].into_iter().map(move |s| (*m, s)))
    {
        let g = [1e-5, -2e-6, 3e-6];
        let mut fl = Fluid::<f64>::with_streaming(size, 0.9, ZBoundary::Periodic, mode);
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
                    "{mode:?} {size:?} step {step} axis {a}: dp {dp:e} vs {:e}",
                    n * g[a]
                );
            }
            p_prev = p;
        }
        assert!((fl.mass() - m0).abs() < 1e-12 * m0);
    }
}

/// A Couette flow with a localised, time-dependent force blob: mass is conserved to round-off
/// and, every step, the momentum change equals the applied force minus what the walls took.
#[test]
fn mass_and_momentum_balance_with_walls_and_forces() {
    for mode in MODES {
        mass_and_momentum_balance(mode);
    }
}

fn mass_and_momentum_balance(mode: Streaming) {
    let size = [6, 5, 8];
    let uw = 0.01;
    let mut fl = Fluid::<f64>::with_streaming(size, 0.7, walls(uw), mode);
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
                "{mode:?} step {step} axis {a}: {dp:e} vs {expect:e}"
            );
        }
        p_prev = p;
    }
    let drift = (fl.mass() - m0).abs() / m0;
    assert!(
        drift < 1e-13,
        "{mode:?}: mass drift {drift:e} over 10⁴ steps"
    );
}

#[test]
fn f32_storage_passes_couette_and_poiseuille_at_paper_velocities() {
    // U_w = 1e-3 as in the paper. Measured: 3.4e-7 of U_w (Couette), 3.2e-6 of u_max
    // (Poiseuille, whose steady state accumulates rounding of the body-force increments).
    // Tolerance 3e-5: ten times the worst measured value, and still a 1e-8 absolute velocity.
    for mode in MODES {
        let size = [4, 3, 16];
        let uw = 1e-3;
        let shear = 2.0 * uw / size[2] as f64;
        let mut fl = Fluid::<f32>::with_streaming(size, 1.0, walls(uw), mode);
        run_to_steady(&mut fl, 1e-13, 50_000);
        let err = couette_error(&fl, shear);
        eprintln!("f32 Couette, {}: relative error {err:e}", mode.name());
        assert!(err < 3e-5, "{mode:?}: f32 Couette relative error {err:e}");

        let tau = 0.5 + (3.0f64 / 16.0).sqrt();
        let nz = 16;
        let nu = (tau - 0.5) / 3.0;
        // Body force such that u_max ≈ 1e-3.
        let g = 1e-3 * 8.0 * nu / (nz * nz) as f64;
        let (u, exact) = poiseuille::<f32>(tau, g, nz, 1e-13, mode);
        let err = max_rel_error(&u, &exact);
        eprintln!("f32 Poiseuille, {}: relative error {err:e}", mode.name());
        assert!(
            err < 3e-5,
            "{mode:?}: f32 Poiseuille relative error {err:e}"
        );
    }
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    // [13, 7, 9]: row-block path; [37, 7, 9]: vector rows. 51 steps: odd, so the AA pattern
    // is compared in its swapped layout (raw arrays and canonical export).
    for (mode, size) in MODES
        .iter()
        .flat_map(|m| [[13, 7, 9], [37, 7, 9]].into_iter().map(move |s| (*m, s)))
    {
        let a = thread_run(1, size, mode);
        let b = thread_run(2, size, mode);
        assert!(
            a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()),
            "{mode:?} {size:?}"
        );
    }
}

fn thread_run(threads: usize, size: [usize; 3], mode: Streaming) -> Vec<f64> {
    {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut fl = Fluid::<f64>::with_streaming(size, 0.8, walls(0.02), mode);
            fl.init_couette(2.0 * 0.02 / 9.0);
            for step in 0..51 {
                fl.force.clear();
                fl.force.add(fl.index(3, 2, step % 9), [1e-4, 2e-5, -1e-5]);
                fl.step();
            }
            let (raw, _) = fl.raw_populations();
            let mut v: Vec<f64> = raw.to_vec();
            v.extend(fl.export_populations().iter().map(|&b| b as f64));
            v.push(fl.mass());
            v.extend(fl.momentum());
            v.push(fl.wall_shear_stress().0);
            v
        })
    }
}

/// The vectorised row kernel (rows of ≥ 16 cells away from the walls; first, interior and
/// last blocks, padding lanes) against the exact Couette profile, in both precisions, and its
/// mass/momentum balance with an odd row length.
#[test]
fn vectorised_rows_are_exact_too() {
    for mode in MODES {
        vectorised_rows_exact(mode);
    }
}

fn vectorised_rows_exact(mode: Streaming) {
    for nx in [40usize, 37] {
        let size = [nx, 3, 12];
        let uw = 1e-3;
        let shear = 2.0 * uw / size[2] as f64;
        let mut fl = Fluid::<f64>::with_streaming(size, 0.8, walls(uw), mode);
        run_to_steady(&mut fl, 1e-17, 100_000);
        let err = couette_error(&fl, shear);
        assert!(err < 1e-10, "{mode:?} f64 nx = {nx}: {err:e}");
        let mut fl = Fluid::<f32>::with_streaming(size, 0.8, walls(uw), mode);
        run_to_steady(&mut fl, 1e-13, 100_000);
        let err = couette_error(&fl, shear);
        eprintln!(
            "vectorised f32 rows (f32 arithmetic), {}, nx = {nx}: Couette error {err:e}",
            mode.name()
        );
        assert!(err < 3e-5, "{mode:?} f32 nx = {nx}: {err:e}");
    }
    // Forced f32 rows (f32 arithmetic): Poiseuille at the magic τ, u_max ≈ 1e-3.
    let tau = 0.5 + (3.0f64 / 16.0).sqrt();
    let nz = 16;
    let nu = (tau - 0.5) / 3.0;
    let g = 1e-3 * 8.0 * nu / (nz * nz) as f64;
    let mut fl = Fluid::<f32>::with_streaming([32, 2, nz], tau, walls(0.0), mode);
    fl.force.set_uniform(Some([g, 0.0, 0.0]));
    run_to_steady(&mut fl, 1e-13, 100_000);
    let h = nz as f64;
    let exact: Vec<f64> = (0..nz)
        .map(|z| g / (2.0 * nu) * (z as f64 + 0.5) * (h - 0.5 - z as f64))
        .collect();
    let err = max_rel_error(&profile(&fl), &exact);
    eprintln!(
        "vectorised f32 rows, forced (Poiseuille), {}: error {err:e}",
        mode.name()
    );
    assert!(err < 3e-5, "{mode:?} f32 forced rows: {err:e}");

    let mut fl = Fluid::<f64>::with_streaming([37, 4, 6], 0.7, walls(0.01), mode);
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
            assert!((dp - expect).abs() < 1e-13, "{mode:?} step {step} axis {a}");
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
    fn check<S: Storage>(size: [usize; 3], tol: f64, mode: Streaming) {
        let mut fl = Fluid::<S>::with_streaming(size, 0.8, walls(0.01), mode);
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
                        "{} {mode:?} {size:?} step {step} cell {idx}: {a:?} vs {b:?}",
                        S::NAME
                    );
                }
            }
            assert!(forced > 0);
        }
    }
    for mode in MODES {
        check::<f64>([37, 5, 6], 1e-16, mode);
        check::<f64>([5, 4, 7], 1e-16, mode);
        check::<f32>([40, 4, 6], 2e-9, mode);
    }
}

/// Both streaming patterns, for the tests that must hold for each.
const MODES: [Streaming; 2] = [Streaming::TwoLattice, Streaming::Aa];

/// A state with every population different (a Couette flow between walls moving in x and y,
/// perturbed cell by cell and direction by direction), so a population read from a wrong
/// slot shows.
fn perturbed<S: Storage>(size: [usize; 3], boundary: ZBoundary, mode: Streaming) -> Fluid<S> {
    let mut fl = Fluid::<S>::with_streaming(size, 0.8, boundary, mode);
    fl.init_couette(2.0 * 0.01 / size[2] as f64);
    for idx in 0..fl.cells() {
        let mut f = fl.populations(idx);
        for (i, v) in f.iter_mut().enumerate() {
            *v += 1e-4 * ((idx * 19 + i) as f64 * 0.7548).sin();
        }
        fl.set_populations(idx, &f);
    }
    fl.keep_step_velocity(true);
    fl
}

/// A time-dependent force on scattered cells (wall planes, interior rows, row ends).
fn push_forces<S: Storage>(fl: &mut Fluid<S>, step: usize) {
    fl.force.clear();
    let cells = fl.cells();
    for k in 0..23 {
        let idx = (k * 7919 + step * 104_729) % cells;
        let s = 1e-4 * ((k % 5) as f64 - 2.0 + 0.1 * step as f64);
        fl.force.add(idx, [s, -0.5 * s, 0.25 * s]);
    }
}

/// Everything observable of a fluid, as bits: canonical populations (checkpoint bytes), the
/// wall exchange, mass, momentum, max speed, the fields, velocity and kept step velocity.
fn observables<S: Storage>(fl: &Fluid<S>) -> Vec<u64> {
    let mut v: Vec<u64> = fl.export_populations().iter().map(|&b| b as u64).collect();
    let ex = fl.wall_exchange();
    let mut x: Vec<f64> = ex.bottom.into_iter().chain(ex.top).collect();
    x.push(fl.mass());
    x.extend(fl.momentum());
    let (s, at) = fl.max_speed();
    x.extend([s, at as f64]);
    let (t, b) = fl.wall_shear_stress();
    x.extend([t, b]);
    let (rho, u) = fl.fields();
    x.extend(rho);
    x.extend(u.iter().flatten());
    for idx in 0..fl.cells() {
        x.extend(fl.velocity(idx));
        x.extend(fl.step_velocity(idx));
        x.extend(fl.populations(idx));
    }
    v.extend(x.iter().map(|a| a.to_bits()));
    v
}

/// The AA pattern gives bitwise the two-lattice results after every step, odd and even
/// (same per-cell arithmetic, wall term added at the same place, same summation order of
/// the wall exchange), with moving walls, forces, kept step velocity, both kernel paths
/// (row-block gather: nx < 16 and wall planes; vector rows with wrap and padding lanes:
/// nx ≥ 16), a periodic box, and both precisions.
#[test]
fn aa_equals_two_lattice_bitwise_after_every_step() {
    fn check<S: Storage>(size: [usize; 3], boundary: ZBoundary) {
        let mut a = perturbed::<S>(size, boundary, Streaming::TwoLattice);
        let mut b = perturbed::<S>(size, boundary, Streaming::Aa);
        assert_eq!(observables(&a), observables(&b));
        for step in 0..9 {
            push_forces(&mut a, step);
            push_forces(&mut b, step);
            a.step();
            b.step();
            assert!(
                observables(&a) == observables(&b),
                "{} {size:?} {boundary:?}: differs after step {}",
                S::NAME,
                step + 1
            );
            // The AA local step computes the row padding too (whole lines, no force there):
            // it must stay exactly at rest.
            let (raw, stride) = b.raw_populations();
            for i in 0..Q {
                for row in 0..size[1] * size[2] {
                    let start = i * stride + row * b.pitch;
                    assert!(
                        raw[start + size[0]..start + b.pitch]
                            .iter()
                            .all(|v| v.load() == 0.0),
                        "{} {size:?}: padding of direction {i}, row {row} not at rest",
                        S::NAME
                    );
                }
            }
        }
    }
    let w = ZBoundary::Walls {
        bottom: [-0.01, 0.004, 0.0],
        top: [0.01, -0.002, 0.0],
    };
    for size in [[13, 10, 9], [37, 6, 7], [16, 1, 3], [5, 4, 1], [1, 1, 4]] {
        check::<f64>(size, w);
        check::<f32>(size, w);
    }
    check::<f64>([33, 5, 4], ZBoundary::Periodic);
    check::<f32>([33, 5, 4], ZBoundary::Periodic);
    check::<f64>([13, 10, 9], ZBoundary::Periodic);
}

/// A checkpoint written after an odd and an even number of steps in either pattern resumes
/// in either, bitwise on the uninterrupted run; and populations set in the swapped layout
/// read back unchanged.
#[test]
fn checkpoints_resume_across_streaming_patterns() {
    let w = walls(0.01);
    for size in [[13, 10, 9], [37, 6, 7]] {
        for n in [4usize, 7] {
            for (from, to) in [
                (Streaming::Aa, Streaming::TwoLattice),
                (Streaming::TwoLattice, Streaming::Aa),
                (Streaming::Aa, Streaming::Aa),
            ] {
                let mut reference = perturbed::<f64>(size, w, Streaming::TwoLattice);
                let mut first = perturbed::<f64>(size, w, from);
                for step in 0..n {
                    push_forces(&mut reference, step);
                    reference.step();
                    push_forces(&mut first, step);
                    first.step();
                }
                let bytes = first.export_populations();
                let mut resumed = Fluid::<f64>::with_streaming(size, 0.8, w, to);
                resumed.keep_step_velocity(true);
                resumed.set_raw_populations(&bytes, first.steps()).unwrap();
                assert_eq!(resumed.steps(), n as u64);
                assert_eq!(resumed.export_populations(), bytes);
                for step in n..n + 5 {
                    push_forces(&mut reference, step);
                    reference.step();
                    push_forces(&mut resumed, step);
                    resumed.step();
                    assert!(
                        observables(&reference) == observables(&resumed),
                        "{size:?} {from:?} -> {to:?} after {n}: differs at step {}",
                        step + 1
                    );
                }
            }
        }
    }
    // set_populations / populations in the swapped layout (after an odd number of steps).
    let mut fl = perturbed::<f64>([13, 10, 9], w, Streaming::Aa);
    fl.step();
    let before = fl.export_populations();
    let f: [f64; Q] = std::array::from_fn(|i| 1e-3 * i as f64);
    let idx = fl.index(12, 0, 8);
    let old = fl.populations(idx);
    fl.set_populations(idx, &f);
    assert_eq!(fl.populations(idx), f);
    fl.set_populations(idx, &old);
    assert_eq!(fl.export_populations(), before);
}

/// The same through the run's checkpoint file format and trait objects, in both precisions:
/// a checkpoint of an AA run after an odd step count, encoded and decoded, resumes a
/// two-lattice fluid (and the reverse) bitwise on the uninterrupted run.
#[test]
fn checkpoint_files_resume_across_streaming_patterns() {
    use crate::fluid::storage::Precision;
    use crate::io::checkpoint::Checkpoint;
    use crate::sim::{driver::restore_fluid, fluid_checkpoint, new_fluid_with, FluidSolver};
    let (size, w) = ([19, 6, 5], walls(0.02));
    let forces = |fl: &mut dyn FluidSolver, step: usize| {
        let f = fl.force_field();
        f.clear();
        f.add((step * 37) % (19 * 6 * 5), [1e-4, -2e-5, 3e-5]);
    };
    for p in [Precision::F64, Precision::F32] {
        for (from, to) in [
            (Streaming::Aa, Streaming::TwoLattice),
            (Streaming::TwoLattice, Streaming::Aa),
        ] {
            let mut run = new_fluid_with(p, from, size, 0.9, w);
            run.init_couette(2.0 * 0.02 / 5.0);
            for step in 0..7 {
                forces(run.as_mut(), step);
                run.step();
            }
            let ck = fluid_checkpoint(run.as_ref(), 7, run.mass(), "", "");
            let ck = Checkpoint::from_bytes(&ck.to_bytes()).unwrap();
            let mut resumed = new_fluid_with(p, to, size, 0.9, w);
            restore_fluid(resumed.as_mut(), &ck).unwrap();
            for step in 7..12 {
                forces(run.as_mut(), step);
                run.step();
                forces(resumed.as_mut(), step);
                resumed.step();
                assert_eq!(run.export_populations(), resumed.export_populations());
                assert_eq!(
                    run.wall_shear_stress().0.to_bits(),
                    resumed.wall_shear_stress().0.to_bits()
                );
            }
            assert_eq!(resumed.steps(), 12, "{p:?} {from:?} -> {to:?}");
        }
    }
}

#[test]
fn populations_loaded_in_the_swapped_layout_give_the_canonical_state() {
    // An AA fluid after an odd step holds the swapped layout; its raw slots, loaded into a
    // fresh AA fluid as swapped, must export the same canonical populations (what the GPU's
    // host copy relies on), and a two-lattice fluid must refuse the swapped layout.
    for boundary in [walls(0.01), ZBoundary::Periodic] {
        let size = [7, 5, 6];
        let mut a = Fluid::<f64>::with_streaming(size, 0.8, boundary, Streaming::Aa);
        a.init_couette(1e-3);
        for _ in 0..3 {
            a.step();
        }
        let (raw, stride) = a.raw_populations();
        let mut bytes = Vec::new();
        for i in 0..Q {
            for row in 0..size[1] * size[2] {
                let start = i * stride + row * a.pitch;
                for v in &raw[start..start + size[0]] {
                    v.write_le(&mut bytes);
                }
            }
        }
        let mut b = Fluid::<f64>::with_streaming(size, 0.8, boundary, Streaming::Aa);
        b.set_populations_in_layout(&bytes, a.steps(), true)
            .unwrap();
        assert!(
            b.export_populations() == a.export_populations(),
            "{boundary:?}"
        );
        let mut c = Fluid::<f64>::with_streaming(size, 0.8, boundary, Streaming::TwoLattice);
        assert!(c.set_populations_in_layout(&bytes, 3, true).is_err());
    }
}
