//! The single-capsule experiment end to end through the binary: thread independence and the
//! effect of membrane viscosity.

mod common;

use common::{run, summary, tmpdir};
use std::path::Path;

/// A small capsule setup: 24³, R = 4 (720 faces), Re = 0.1 (t* = 192 steps at Ca = 0.2).
const SMALL: &str = r#"
[domain]
size = [24, 24, 24]
tau = 1.0
[flow]
reynolds = 0.1
[capsule]
radius = 4.0
mesh = 6
capillary = 0.2
[run]
duration = 4.0
output_every = 0.1
vtk_every = 2.0
"#;

#[test]
fn one_and_two_threads_give_identical_capsule_series() {
    let dir = tmpdir("single", "threads");
    let a = run(&dir, "t1", SMALL, &["--threads", "1"]);
    let b = run(&dir, "t2", SMALL, &["--threads", "2"]);
    for f in ["capsules.csv", "fluid.csv"] {
        let (x, y) = (
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
        );
        assert!(x == y, "{f} differs between 1 and 2 threads");
    }
    // Every output a user expects is there.
    for f in [
        "summary.json",
        "fit.csv",
        "fit.png",
        "fit.svg",
        "membranes.pvd",
        "fluid.pvd",
        "config.resolved.toml",
    ] {
        assert!(a.join(f).exists(), "missing {f}");
    }
    let vtp = std::fs::read(a.join("vtk/membranes_000000384.vtp")).unwrap();
    let head = String::from_utf8_lossy(&vtp[..2000]);
    for name in [
        "force",
        "velocity",
        "I1",
        "energy_density",
        "viscous_tension",
    ] {
        assert!(
            head.contains(&format!("Name=\"{name}\"")),
            "vtp lacks {name}"
        );
    }
    let s = summary(&a);
    for k in ["D", "theta", "r1", "r2", "r3"] {
        assert!(
            s[k]["mean"].as_f64().is_some() && s[k]["err"].as_f64().is_some(),
            "summary lacks {k}"
        );
    }
    for k in ["D_bar", "D_bar_err", "t_L", "t_L_err", "omega", "omega_err"] {
        assert!(s[k].as_f64().unwrap().is_finite(), "summary lacks {k}");
    }
    assert_eq!(s["inputs"]["N"], 1);
}

fn steady(dir: &Path, key: &str) -> f64 {
    summary(dir)[key]["mean"].as_f64().unwrap()
}

/// Membrane viscosity at fixed Ca: the steady deformation and the inclination both drop from
/// Bq = 0 to 10 to 50, and the Bq = 50 run stays stable for 20 t*.
#[test]
fn membrane_viscosity_lowers_deformation_and_inclination() {
    let dir = tmpdir("single", "bq");
    let mut d = Vec::new();
    let mut theta = Vec::new();
    for bq in ["0.0", "10.0", "50.0"] {
        let out = run(
            &dir,
            &format!("bq{bq}"),
            SMALL,
            &[
                "--set",
                &format!("capsule.boussinesq={bq}"),
                "--set",
                "run.duration=20.0",
                "--set",
                "run.vtk_every=0",
            ],
        );
        d.push(steady(&out, "D"));
        theta.push(steady(&out, "theta"));
        let csv = std::fs::read_to_string(out.join("capsules.csv")).unwrap();
        let vol = csv
            .lines()
            .skip(1)
            .map(|l| l.split(',').nth(11).unwrap().parse::<f64>().unwrap().abs())
            .fold(0.0, f64::max);
        // The 2-point kernel's interpolated velocity is not divergence-free and the capsule
        // slowly loses volume (measured here: 0.64 % after 20 t* at Bq = 0, R = 4); 1 % keeps
        // a factor of 1.5 and catches a runaway.
        assert!(vol < 1e-2, "Bq = {bq}: volume error {vol}");
    }
    eprintln!("D = {d:?}, θ = {theta:?}");
    assert!(d[0] > d[1] && d[1] > d[2], "D does not drop with Bq: {d:?}");
    assert!(
        theta[0] > theta[1] && theta[1] > theta[2],
        "θ does not drop with Bq: {theta:?}"
    );
}

/// Bending resistance stiffens the membrane against curvature changes: at Ca = 0.2 the steady
/// deformation falls monotonically with κ/(k_S R²) from 0 to 0.005 to 0.05 (measured: D = 0.363,
/// 0.355, 0.298; a bending energy of 4πκD² against an elastic one of order k_S R² D² makes
/// κ/(k_S R²) = 0.05 a 10–20 % stiffening), and κ = bending·k_S R² is resolved.
#[test]
fn bending_lowers_deformation() {
    let dir = tmpdir("single", "bend");
    let mut d = Vec::new();
    for b in ["0.0", "0.005", "0.05"] {
        let out = run(
            &dir,
            &format!("b{b}"),
            SMALL,
            &[
                "--set",
                &format!("capsule.bending={b}"),
                "--set",
                "run.duration=6.0",
                "--set",
                "run.vtk_every=0",
            ],
        );
        d.push(steady(&out, "D"));
        let resolved = std::fs::read_to_string(out.join("config.resolved.toml")).unwrap();
        assert!(
            resolved.contains("kappa ="),
            "κ not in config.resolved.toml"
        );
    }
    eprintln!("D(κ = 0, 0.005, 0.05) = {d:?}");
    assert!(d[0] > d[1] && d[1] > d[2], "D does not drop with κ: {d:?}");
    // A small κ is a small correction; a ten times larger one is not.
    assert!(
        (d[0] - d[1]) / d[0] < 0.05,
        "κ = 0.005 changes D by > 5 %: {d:?}"
    );
    assert!(
        (d[0] - d[2]) / d[0] > 0.05,
        "κ = 0.05 hardly changes D: {d:?}"
    );
}
