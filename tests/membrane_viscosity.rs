//! The semi-implicit node move of the membrane viscosity (`ibm.viscous_move =
//! "self_mobility"`, issue 17), end to end through the binary on the quick capsule
//! (R = 5, 32³, Re = 0.05) at Ca = 0.2, Bq = 50.

mod common;

use common::{summary, tmpdir};
use std::path::Path;
use std::process::Command;

const BASE: &str = include_str!("../examples/quick_capsule.toml");

/// Runs the quick capsule at Bq = 50 with the given Maxwell spring, scheme and duration;
/// returns whether it finished and the output folder.
fn run(
    dir: &Path,
    name: &str,
    e_m: f64,
    scheme: &str,
    duration: f64,
) -> (bool, std::path::PathBuf) {
    let cfg = dir.join("quick.toml");
    std::fs::write(&cfg, BASE).unwrap();
    let out = dir.join(name);
    let o = Command::new(env!("CARGO_BIN_EXE_capsflow"))
        .arg("run")
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .arg("--quiet")
        .args(["--set", "capsule.boussinesq=50"])
        .args(["--set", &format!("capsule.maxwell_modulus={e_m}")])
        .args(["--set", &format!("ibm.viscous_move=\"{scheme}\"")])
        .args(["--set", &format!("run.duration={duration}")])
        .args(["--set", "run.vtk_every=100"])
        .output()
        .unwrap();
    (o.status.success(), out)
}

fn steady(s: &serde_json::Value, key: &str) -> f64 {
    s[key]["mean"].as_f64().unwrap()
}

/// Where the explicit step is stable (E_M/k_S = 18, the automatic spring here) the
/// semi-implicit move gives the same capsule: steady D and θ over 4 t* within 0.5 %
/// (measured 0.1 % and 0.02 % over 16 t*; the slip it allows is m·|Δφ_v| per step).
#[test]
fn self_mobility_matches_explicit_where_both_are_stable() {
    let dir = tmpdir("visc", "agree");
    let (ok_e, e) = run(&dir, "explicit", 18.0, "explicit", 4.0);
    let (ok_s, s) = run(&dir, "self", 18.0, "self_mobility", 4.0);
    assert!(ok_e && ok_s);
    let (se, ss) = (summary(&e), summary(&s));
    for key in ["D", "theta"] {
        let (a, b) = (steady(&se, key), steady(&ss, key));
        assert!(
            (a - b).abs() < 5e-3 * a.abs(),
            "{key}: explicit {a}, self-mobility {b}"
        );
    }
}

/// With a spring 4× stiffer (E_M/k_S = 72, t_M γ̇ = 0.14) the explicit step blows up at
/// 4.3 t*; the semi-implicit move runs 6 t* with the volume held to 10⁻³.
#[test]
fn self_mobility_outlasts_the_explicit_step_at_a_stiff_spring() {
    let dir = tmpdir("visc", "stiff");
    let (ok_e, _) = run(&dir, "explicit", 72.0, "explicit", 6.0);
    assert!(
        !ok_e,
        "the explicit step was expected to go unstable before 6 t*"
    );
    let (ok_s, s) = run(&dir, "self", 72.0, "self_mobility", 6.0);
    assert!(ok_s, "the semi-implicit move went unstable");
    let text = std::fs::read_to_string(s.join("capsules.csv")).unwrap();
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = head.iter().position(|h| *h == "volume_error").unwrap();
    let worst = lines
        .map(|l| l.split(',').nth(col).unwrap().parse::<f64>().unwrap().abs())
        .fold(0.0, f64::max);
    assert!(worst < 1e-3, "volume error {worst}");
}
