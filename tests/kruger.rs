//! Small-deformation validation (Krüger, Varnik & Raabe 2011; docs/design.md §1): a Skalak C = 1
//! capsule at Ca = 0.01 in simple shear approaches D = 25/4·Ca and θ = π/4 − 6.06 Ca as the
//! resolution grows. Long (minutes): run with
//! `cargo test --release --test kruger -- --ignored --nocapture`.

use std::path::PathBuf;
use std::process::Command;

fn run(radius: f64, mesh: usize, law: &str, duration: f64) -> (f64, f64, f64, f64) {
    run_with(radius, mesh, law, duration, "f64")
}

/// [`run`] with the membrane face kernel in `force_precision` (`"f64"` or `"f32"`).
fn run_with(
    radius: f64,
    mesh: usize,
    law: &str,
    duration: f64,
    force_precision: &str,
) -> (f64, f64, f64, f64) {
    let n = (10.0 * radius).round() as usize;
    let nxy = (8.0 * radius).round() as usize;
    let dir = std::env::temp_dir().join(format!(
        "capsflow-kruger-{law}-{radius}-{force_precision}-{}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let cfg: PathBuf = dir.join("c.toml");
    std::fs::write(
        &cfg,
        format!(
            "[domain]\nsize = [{nxy}, {nxy}, {n}]\ntau = 1.0\n[flow]\nreynolds = 0.02\n[capsule]\nradius = {radius}\n\
             mesh = {mesh}\nlaw = \"{law}\"\ncapillary = 0.01\nforce_precision = \"{force_precision}\"\n[run]\nduration = {duration}\noutput_every = 0.25\n"
        ),
    )
    .unwrap();
    let t = std::time::Instant::now();
    let o = Command::new(env!("CARGO_BIN_EXE_capsflow"))
        .args([
            "run",
            cfg.to_str().unwrap(),
            "--out",
            dir.join("out").to_str().unwrap(),
            "--quiet",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("out/summary.json")).unwrap())
            .unwrap();
    let csv = std::fs::read_to_string(dir.join("out/capsules.csv")).unwrap();
    let last = csv
        .lines()
        .last()
        .unwrap()
        .split(',')
        .map(|v| v.parse::<f64>().unwrap())
        .collect::<Vec<_>>();
    (
        s["D"]["mean"].as_f64().unwrap(),
        s["theta"]["mean"].as_f64().unwrap(),
        last[11],
        t.elapsed().as_secs_f64(),
    )
}

#[test]
#[ignore = "minutes: resolution study of the small-deformation benchmark"]
fn skalak_capsule_approaches_small_deformation_theory() {
    let ca = 0.01;
    let d_theory = 25.0 / 4.0 * ca;
    let theta_theory = std::f64::consts::FRAC_PI_4 - 6.06 * ca;
    let mut rows = Vec::new();
    // 120 t* as in the benchmark at R = 5 and 8; 60 t* at R = 12 (5·10⁴ steps of 1.1·10⁶ cells
    // would take half an hour), where the fit's asymptote carries the steady value.
    for (radius, mesh, duration) in [(5.0, 8, 120.0), (8.0, 11, 120.0), (12.0, 16, 60.0)] {
        let (d, theta, vol, secs) = run(radius, mesh, "skalak", duration);
        eprintln!("R = {radius:>4}: D = {d:.5} ({:+.2} % of 25/4 Ca), θ = {theta:.4} (theory {theta_theory:.4}), volume error {vol:.1e}, {secs:.0} s", 100.0 * (d / d_theory - 1.0));
        rows.push((radius, d, theta, vol));
    }
    // Extrapolate D linearly in 1/R through the two finest resolutions.
    let (r1, d1) = (rows[1].0, rows[1].1);
    let (r2, d2) = (rows[2].0, rows[2].1);
    let d_inf = d2 + (d2 - d1) * (1.0 / r2) / (1.0 / r1 - 1.0 / r2);
    eprintln!(
        "D extrapolated to 1/R → 0: {d_inf:.5} ({:+.2} %)",
        100.0 * (d_inf / d_theory - 1.0)
    );
    let best = (rows[2].1 / d_theory - 1.0)
        .abs()
        .min((d_inf / d_theory - 1.0).abs());
    assert!(best < 0.05, "D does not approach 25/4 Ca within 5 %");
    // D decreases towards theory as the resolution grows.
    assert!(rows[0].1 > rows[2].1);
    for (radius, _, theta, vol) in &rows {
        assert!(
            (theta - theta_theory).abs() < 0.02 * std::f64::consts::PI,
            "R = {radius}: θ = {theta}"
        );
        assert!(vol.abs() < 1e-3, "R = {radius}: volume error {vol}");
    }
}

#[test]
#[ignore = "minutes: the neo-Hookean law at one resolution"]
fn neo_hookean_capsule_matches_small_deformation_theory() {
    let ca = 0.01;
    let (d, theta, vol, secs) = run(8.0, 11, "neo_hookean", 120.0);
    eprintln!("neo-Hookean R = 8: D = {d:.5}, θ = {theta:.4}, volume error {vol:.1e}, {secs:.0} s");
    assert!((d / (25.0 / 4.0 * ca) - 1.0).abs() < 0.1);
    assert!(
        (theta - (std::f64::consts::FRAC_PI_4 - 6.06 * ca)).abs() < 0.02 * std::f64::consts::PI
    );
    assert!(vol.abs() < 1e-3);
}

/// The single-precision face kernel (`[capsule] force_precision = "f32"`) on the benchmark at
/// R = 5 (the resolution of examples/kruger2011.toml, 120 t*): the steady D within 0.5 % of the
/// f64 kernel's, θ within 0.1 % (issue 23, item 3). About two minutes on two cores.
#[test]
#[ignore = "minutes: the f32 face kernel against f64 on the small-deformation benchmark"]
fn f32_face_kernel_matches_f64_on_small_deformation_benchmark() {
    let (d64, t64, _, s64) = run_with(5.0, 8, "skalak", 120.0, "f64");
    let (d32, t32, vol, s32) = run_with(5.0, 8, "skalak", 120.0, "f32");
    let (dd, dt) = (d32 / d64 - 1.0, t32 / t64 - 1.0);
    eprintln!(
        "R = 5: D f64 {d64:.6}, f32 {d32:.6} ({:+.4} %); θ f64 {t64:.6}, f32 {t32:.6} ({:+.4} %); \
         f32 volume error {vol:.1e}; {s64:.0} s and {s32:.0} s",
        100.0 * dd,
        100.0 * dt
    );
    assert!(dd.abs() < 5e-3, "D differs by {:.3} %", 100.0 * dd);
    assert!(dt.abs() < 1e-3, "θ differs by {:.3} %", 100.0 * dt);
    assert!(vol.abs() < 1e-3, "volume error {vol}");
}
