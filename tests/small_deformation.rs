//! Small-deformation theory with membrane viscosity (issue 17 item 4): a capsule at Ca = 0.01
//! against the first-order steady shape of `capsflow::analysis::small_deformation` (Skalak
//! C = 1, λ = 1, μ_s = μ_d = μ_m). At this order D does not depend on Bq and the viscosity turns
//! the capsule towards the flow: π/4 − θ = Ca (97/16 + 7/5 Bq).
//!
//! What a lattice run cannot remove: the walls (6.4 R apart in the quick box), the IB
//! membrane's effective radius (D is 6–9 % above 25/4·Ca) and R = 5 nodes per radius. The
//! tolerances are set from the measurements in docs/validation.md, §"Small-deformation theory".

mod common;

use capsflow::analysis::small_deformation::{steady_shape, Membrane};
use common::{run, summary, tmpdir};
use std::f64::consts::FRAC_PI_4;
use std::path::Path;

const BASE: &str = include_str!("../examples/quick_capsule.toml");
const CA: f64 = 0.01;

/// The steady θ and D of a run, and the theory at its Bq and Maxwell time t_M γ̇ =
/// Bq·Ca/(E_M/k_S).
fn measured(dir: &Path) -> (f64, f64, f64, f64) {
    let s = summary(dir);
    let bq = s["inputs"]["Bq"].as_f64().unwrap();
    let e_m = s["inputs"]["maxwell_modulus"]
        .as_f64()
        .unwrap_or(f64::INFINITY);
    let t = steady_shape(&Membrane {
        capillary: CA,
        boussinesq: bq,
        area_over_shear: 3.0,
        maxwell_time: if bq > 0.0 { bq * CA / e_m } else { 0.0 },
    });
    (
        s["theta"]["mean"].as_f64().unwrap(),
        s["D"]["mean"].as_f64().unwrap(),
        t.inclination,
        t.deformation,
    )
}

/// Runs the capsule at Ca = 0.01 for 6 shear times (600 t*; its elastic and viscous times are
/// 0.01 and 0.02 shear times, so it is steady long before the last fifth).
fn case(dir: &Path, name: &str, bq: f64, extra: &[&str]) -> (f64, f64, f64, f64) {
    let bq_set = format!("capsule.boussinesq={bq}");
    let mut args = vec![
        "--set",
        "capsule.capillary=0.01",
        "--set",
        &bq_set,
        "--set",
        "run.duration=600",
        "--set",
        "run.output_every=2",
        "--set",
        "run.vtk_every=1000",
    ];
    args.extend_from_slice(extra);
    measured(&run(dir, name, BASE, &args))
}

/// The quick box (R = 5, 32³, Re = 0.05), Bq = 0 and 2: θ at Bq = 0 within 0.01 rad of the
/// theory's 0.7251 (measured 0.7184 here, 0.7246 in a 64³ box: the walls); the viscous turn
/// θ(2) − θ(0) within 15 % of the theory's −0.0271 at t_M γ̇ = 0.05 (measured −0.0249, 92 %;
/// 94 % at 48³ and 64³); D(2)/D(0) within 0.5 % of the theory's 0.989 (measured 0.991).
#[test]
fn membrane_viscosity_turns_the_capsule_as_small_deformation_theory_says() {
    let dir = tmpdir("smalldef", "quick");
    let (th0, d0, th0_t, d0_t) = case(&dir, "bq0", 0.0, &[]);
    let (th2, d2, th2_t, d2_t) = case(&dir, "bq2", 2.0, &[]);
    eprintln!(
        "theta {th0:.5} / {th2:.5} (theory {th0_t:.5} / {th2_t:.5}), D {d0:.5} / {d2:.5} (theory {d0_t:.5} / {d2_t:.5})"
    );
    assert!(
        (th0 - th0_t).abs() < 0.01,
        "θ(Bq = 0) = {th0}, theory {th0_t}"
    );
    let (turn, turn_t) = (th2 - th0, th2_t - th0_t);
    assert!(turn_t < -0.02);
    assert!(
        (turn / turn_t - 1.0).abs() < 0.15,
        "θ(2) − θ(0) = {turn:.5}, theory {turn_t:.5}"
    );
    assert!(
        ((d2 / d0) / (d2_t / d0_t) - 1.0).abs() < 5e-3,
        "D(2)/D(0) = {}, theory {}",
        d2 / d0,
        d2_t / d0_t
    );
    // first order: the theory's D is 25/4·Ca to 1 %; the run's within 12 % (measured +10 %: the effective radius and the walls)
    assert!((d0_t / (6.25 * CA) - 1.0).abs() < 0.01);
    assert!(
        (d0 / d0_t - 1.0).abs() < 0.12,
        "D(Bq = 0) = {d0}, theory {d0_t}"
    );
    assert!(FRAC_PI_4 - th0 > 0.0 && th0 > th2);
}

/// The same at R = 8 (2420 faces) in a 64³ box (walls 8R apart): the turn within 10 % of the
/// theory (measured −0.0258, 95 %, D(2)/D(0) = 0.992); about 8 minutes on two cores.
#[test]
#[ignore]
fn membrane_viscosity_turn_at_the_papers_resolution() {
    let dir = tmpdir("smalldef", "r8");
    let r8 = [
        "--set",
        "capsule.radius=8",
        "--set",
        "capsule.mesh=11",
        "--set",
        "domain.size=[64,64,64]",
    ];
    let (th0, d0, th0_t, d0_t) = case(&dir, "bq0", 0.0, &r8);
    let (th2, d2, th2_t, d2_t) = case(&dir, "bq2", 2.0, &r8);
    eprintln!(
        "R = 8: theta {th0:.5} / {th2:.5} (theory {th0_t:.5} / {th2_t:.5}), D {d0:.5} / {d2:.5}"
    );
    let (turn, turn_t) = (th2 - th0, th2_t - th0_t);
    assert!(
        (turn / turn_t - 1.0).abs() < 0.1,
        "θ(2) − θ(0) = {turn:.5}, theory {turn_t:.5}"
    );
    assert!(((d2 / d0) / (d2_t / d0_t) - 1.0).abs() < 5e-3);
}
