//! Suspensions end to end (issue 5): placement from `[suspension]`, the particle stress and
//! the two relative viscosities against each other and against Einstein, thread independence,
//! and a dense suspension kept apart by the contact forces.

use capsflow::config;
use capsflow::io::csv::Table;
use capsflow::sim::capsule_run;
use capsflow::units::Derived;
mod common;

use common::{run, summary, tmpdir, DENSE};
use std::path::Path;

/// Columns of a CSV by name.
fn csv(path: &Path) -> std::collections::HashMap<String, Vec<f64>> {
    let t = Table::read(path).unwrap();
    t.header
        .iter()
        .map(|h| (h.clone(), t.column(h).unwrap()))
        .collect()
}

fn centres(text: &str, sets: &[&str]) -> Result<Vec<[f64; 3]>, String> {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    let l = config::parse(text, "t.toml", &sets).map_err(|e| e.0)?;
    let d = Derived::from_config(&l.config);
    let sys = capsule_run::build(&l, &d, Path::new(".")).map_err(|e| format!("{e:#}"))?;
    Ok(sys.capsules.shapes().iter().map(|s| s.centroid).collect())
}

#[test]
fn placement_reaches_phi_keeps_the_gap_and_repeats_with_the_seed() {
    for packing in ["random", "fcc"] {
        let text = DENSE.replace("\"fcc\"", &format!("\"{packing}\""));
        let phi = if packing == "fcc" { 0.25 } else { 0.15 };
        let text = text.replace(
            "volume_fraction = 0.25",
            &format!("volume_fraction = {phi}"),
        );
        let c = centres(&text, &[]).unwrap();
        // φ within one capsule (the mesh volume, slightly below 4/3 π R³, counts).
        let v = 36.0f64.powi(3);
        let one = 4.0 / 3.0 * std::f64::consts::PI * 64.0 / v;
        let reached = c.len() as f64 * one;
        assert!(
            (reached - phi).abs() <= one * 1.05,
            "{packing}: {} capsules, φ = {reached:.3} for {phi}",
            c.len()
        );
        // Surfaces ≥ 1 apart (minimum image in x and y); membranes clear of the walls.
        for a in 0..c.len() {
            assert!(c[a][2] - 4.0 > 1.5 && 35.0 - c[a][2] - 4.0 > 1.5);
            for b in 0..a {
                let mut d2 = 0.0;
                for (k, (p, q)) in c[a].iter().zip(&c[b]).enumerate() {
                    let mut d = p - q;
                    if k < 2 {
                        d -= 36.0 * (d / 36.0).round();
                    }
                    d2 += d * d;
                }
                assert!(
                    d2.sqrt() >= 9.0 - 1e-9,
                    "{packing}: capsules {a}, {b} {}",
                    d2.sqrt()
                );
            }
        }
        assert_eq!(c, centres(&text, &[]).unwrap(), "same seed, same layout");
        assert_ne!(c, centres(&text, &["suspension.seed=4"]).unwrap());
    }
    let e = centres(DENSE, &["suspension.volume_fraction=0.6"]).unwrap_err();
    assert!(
        e.contains("suspension.volume_fraction") && e.contains("φ ≤"),
        "{e}"
    );
    let e = centres(DENSE, &["suspension.count=0"]).unwrap_err();
    assert!(e.contains("suspension.count"), "{e}");
    let e = centres(&DENSE.replace("seed = 3", "seed = 3\ncount = 4"), &[]).unwrap_err();
    assert!(e.contains("not both"), "{e}");
    let e = centres(DENSE, &["capsule.centres=[[18.0, 18.0, 18.0]]"]).unwrap_err();
    assert!(
        e.contains("capsule.centres") && e.contains("[suspension]"),
        "{e}"
    );
}

/// One stiff capsule (Ca = 0.002, D ≈ 0.014) in a 32³ box: the particle stress from the
/// stresslet and the excess wall shear stress are the same quantity (the IB capsule's inside is
/// fluid of the same viscosity), so they agree within their statistical errors; and the
/// intrinsic viscosity is Einstein's 5/2 — for the capsule's hydrodynamic radius R + ½ Δx of
/// the two-point kernel (measured: (μ_r − 1)/φ = 3.45 at R = 5, 32³; 3.39 at R = 5, 48³;
/// 2.99 at R = 8, 52³, i.e. R_h − R = 0.53, 0.53, 0.49 Δx).
#[test]
fn stresslet_viscosity_equals_wall_viscosity_and_einstein() {
    let dir = tmpdir("susp", "einstein");
    let text = r#"
[domain]
size = [32, 32, 32]
tau = 1.0
[flow]
reynolds = 0.005
[capsule]
radius = 5.0
mesh = 8
capillary = 0.002
[run]
duration = 133.0
output_every = 1.0
"#;
    let out = run(&dir, "stiff", text, &[]);
    let s = summary(&out);
    let f = |k: &str| s[k].as_f64().unwrap();
    let phi = s["inputs"]["phi"].as_f64().unwrap();
    let (mu, mu_err, wall, wall_err) =
        (f("mu_r"), f("mu_r_err"), f("mu_r_wall"), f("mu_r_wall_err"));
    eprintln!(
        "stiff capsule: phi {phi:.4}, mu_r {mu:.5} ± {mu_err:.1e} (stresslet), {wall:.5} ± {wall_err:.1e} (walls), D {}",
        s["D"]["mean"]
    );
    let sigma = (mu_err * mu_err + wall_err * wall_err).sqrt();
    assert!(
        (mu - wall).abs() <= 3.0 * sigma + 1e-4,
        "stresslet {mu} vs wall {wall} (σ {sigma:e})"
    );
    // Einstein with the hydrodynamic volume fraction φ_h = φ ((R + ½)/R)³; the remaining
    // +4 % are the walls (6.4 R apart) and the periodic images.
    let phi_h = phi * (5.5f64 / 5.0).powi(3);
    let ratio = (mu - 1.0) / (2.5 * phi_h);
    eprintln!(
        "(mu_r - 1)/(2.5 phi_h) = {ratio:.4}; with the nominal phi {:.4}",
        (mu - 1.0) / (2.5 * phi)
    );
    assert!((ratio - 1.0).abs() < 0.1, "Einstein: {ratio}");
    assert!(s["D"]["mean"].as_f64().unwrap() < 0.02, "nearly rigid");
}

/// An elongated capsule pulls on the fluid along its long axis: Σ^p_xz > 0, and the first
/// normal stress difference is positive (Ca = 0.2, quick setup).
#[test]
fn elongated_capsules_give_positive_particle_stress() {
    let dir = tmpdir("susp", "elongated");
    let text = DENSE.replace(
        "[suspension]\nvolume_fraction = 0.25\npacking = \"fcc\"\nseed = 3\n",
        "",
    );
    let out = run(&dir, "one", &text, &["--set", "run.duration=2.0"]);
    let c = csv(&out.join("suspension.csv"));
    let last = c["sxz_particle"].len() - 1;
    assert!(c["mean_D"][last] > 0.1, "D = {}", c["mean_D"][last]);
    assert!(c["sxz_particle"][last] > 0.0 && c["n1_particle"][last] > 0.0);
    assert!(c["sxz_elastic"][last] > 0.0);
    assert_eq!(
        c["sxz_contact"][last], 0.0,
        "a single capsule has no partner"
    );
}

/// `ibm.volume_constraint` on the dense case: every capsule keeps its reference volume to
/// round-off (the default run of the test below drifts to about 0.3 %), and the contact still
/// keeps the membranes apart.
#[test]
fn the_volume_constraint_holds_the_volumes_of_squeezed_capsules() {
    let dir = tmpdir("susp", "dense_vc");
    let out = run(
        &dir,
        "vc",
        DENSE,
        &[
            "--set",
            "capsule.capillary=1.0",
            "--set",
            "capsule.boussinesq=10",
            "--set",
            "run.duration=1.0",
            "--set",
            "ibm.volume_constraint=true",
        ],
    );
    let c = csv(&out.join("suspension.csv"));
    let vol = c["max_volume_error"].iter().copied().fold(0.0, f64::max);
    let min_gap = c["min_gap"].iter().copied().fold(f64::INFINITY, f64::min);
    eprintln!("dense φ = 0.25 with the volume constraint: max volume error {vol:.2e}, min gap {min_gap:.3}");
    assert!(vol < 1e-9, "volume error {vol} with the constraint");
    assert!(min_gap > 0.2, "membranes came within {min_gap}");
}

/// A φ = 0.25 fcc suspension of soft viscous capsules (Ca = 1, Bq = 10) sheared by 2 strain
/// units, so that layers slide past each other and membranes meet: identical outputs with 1
/// and 2 threads; the contact forces keep every pair of membranes apart, volumes hold, and
/// the particle stress (with a viscous part) and both relative viscosities are written.
/// The spreading fused into the fluid's sweep (the default) and the separate pass give the
/// same bits, in a dense box (φ = 0.25) between walls, with the two-point and the 3-point
/// kernel, on one and two threads.
#[test]
fn fused_and_separate_spreading_give_the_same_run() {
    let dir = tmpdir("susp", "fused");
    for kernel in ["two_point", "peskin3"] {
        let k = format!("ibm.kernel=\"{kernel}\"");
        let sets = [
            "--set",
            &k,
            "--set",
            "capsule.capillary=1.0",
            "--set",
            "run.duration=0.3",
        ];
        let fused = run(
            &dir,
            &format!("{kernel}_fused"),
            DENSE,
            &[&sets[..], &["--threads", "2"]].concat(),
        );
        for threads in ["1", "2"] {
            let separate = run(
                &dir,
                &format!("{kernel}_separate_{threads}"),
                DENSE,
                &[
                    &sets[..],
                    &["--set", "ibm.fused_spreading=false", "--threads", threads],
                ]
                .concat(),
            );
            for f in ["capsules.csv", "suspension.csv", "fluid.csv"] {
                assert_eq!(
                    std::fs::read(fused.join(f)).unwrap(),
                    std::fs::read(separate.join(f)).unwrap(),
                    "{kernel}: {f} differs between the fused and the separate spreading ({threads} threads)"
                );
            }
        }
        // the capsules carry stress, so the forces spread were not trivial
        let c = csv(&fused.join("suspension.csv"));
        let mu = *c["mu_r_stresslet"].last().unwrap();
        assert!(mu > 1.02, "{kernel}: μ_r = {mu}");
    }
}

#[test]
fn dense_suspension_is_thread_independent_and_stays_apart() {
    let dir = tmpdir("susp", "dense");
    let sets = [
        "--set",
        "capsule.capillary=1.0",
        "--set",
        "capsule.boussinesq=10",
        "--set",
        "run.duration=2.0",
    ];
    let a = run(
        &dir,
        "t1",
        DENSE,
        &[&sets[..], &["--threads", "1"]].concat(),
    );
    let b = run(
        &dir,
        "t2",
        DENSE,
        &[&sets[..], &["--threads", "2"]].concat(),
    );
    for f in ["capsules.csv", "suspension.csv", "fluid.csv"] {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{f} differs between 1 and 2 threads"
        );
    }
    let c = csv(&a.join("suspension.csv"));
    let n = c["time"].len();
    let min_gap = c["min_gap"].iter().copied().fold(f64::INFINITY, f64::min);
    let vol = c["max_volume_error"].iter().copied().fold(0.0, f64::max);
    eprintln!(
        "dense φ = 0.25: min gap {min_gap:.3}, max volume error {vol:.2e}, mu_r {:.3} (stresslet) {:.3} (walls), contact pairs {}",
        c["mu_r_stresslet"][n - 1],
        c["mu_r_wall"][n - 1],
        c["contact_pairs"].iter().copied().fold(0.0, f64::max)
    );
    assert!(min_gap > 0.2, "membranes came within {min_gap}");
    assert!(
        min_gap < 1.0,
        "no two membranes approached: the test does not test contact"
    );
    assert!(c["contact_pairs"].iter().any(|&p| p > 0.0));
    assert!(vol < 5e-3, "volume error {vol}");
    assert!(c["mu_r_stresslet"][n - 1] > 1.2, "μ_r at φ = 0.25");
    assert!(
        c["sxz_viscous"][n - 1] > 0.0,
        "Bq = 10 has a viscous stress"
    );
    // the paper's Σ^p = Σ^e + Σ^v; the contact stresslet beside it, not in it
    #[allow(clippy::needless_range_loop)] // six columns at the same row
    for i in 0..n {
        let (e, v, k) = (
            c["sxz_elastic"][i],
            c["sxz_viscous"][i],
            c["sxz_contact"][i],
        );
        assert!((c["sxz_particle"][i] - (e + v)).abs() < 1e-6 * (e.abs() + v.abs()) + 1e-15);
        assert!((c["mu_r_stresslet"][i] - (1.0 + e + v)).abs() < 1e-6);
        assert!((c["mu_r_contact"][i] - (1.0 + e + v + k)).abs() < 1e-6);
    }
    assert!(
        c["sxz_contact"].iter().any(|&k| k != 0.0),
        "contact acted, so its stresslet is not zero"
    );
    let s = summary(&a);
    let r = 4.0 / 3.0 * std::f64::consts::PI * s["inputs"]["R"].as_f64().unwrap().powi(3);
    let cells: f64 = s["inputs"]["size"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .product();
    let phi = s["inputs"]["N"].as_f64().unwrap() * r / cells;
    assert!((s["inputs"]["phi"].as_f64().unwrap() - phi).abs() < 1e-12);
    assert!(s["inputs"]["phi_mesh"].as_f64().unwrap() < phi);
    for k in [
        "mu_r",
        "mu_r_wall",
        "mu_r_contact",
        "Ca_eff",
        "sigma_v_over_sigma_p",
    ] {
        assert!(s[k].is_number(), "summary.json: {k}");
    }
    assert!(s["inputs"]["N"].as_u64().unwrap() > 20);
}

/// The issue's stress test, at the reduced size of `examples/dense_small.toml` (85 capsules of
/// R = 5 at φ = 0.4 in 48³): Ca = 1, Bq = 50 for 20 t* at Re 0.05 with the paper's two-point
/// kernel, the default k_V, the automatic spring (t_M γ̇ = 0.05) and the volume constraint,
/// without an overlap, NaN or a volume error above 0.5 %. 60 000 coupled steps: about 35 min
/// on one free core. Re 0.05 stands in for the paper's 0.01 here because the two agree to
/// 0.12 % in ⟨D⟩ and 0.2 % in μ_r at 5 t* (the test below runs those 5 t* at Re 0.01); during
/// the first 2 t* Re 0.05 is up to 12 % high in ⟨D⟩ (docs/validation.md §7).
///
/// Before the two-step mean of the viscous move (docs/validation.md §7) this case stopped by
/// the face mode at 1.7–1.95 t* (5.1 t* with the 3-point kernel, 5.65 t* at scale 256).
#[test]
#[ignore]
fn dense_viscous_suspension_survives_twenty_capillary_times() {
    let (c, out) = dense_small(
        "phi04",
        &[
            "capsule.capillary=1.0",
            "capsule.boussinesq=50",
            "ibm.volume_constraint=true",
            "run.duration=20",
        ],
    );
    let (min_gap, vol) = (min_gap(&c), max_volume_error(&c));
    let s = summary(&out);
    eprintln!(
        "φ = 0.4, Ca = 1, Bq = 50, 20 t*: min gap {min_gap:.3}, max volume error {vol:.2e}, mu_r {} ± {}, mu_r_wall {} ± {}, <D> {}, Σv/Σp {}",
        s["mu_r"], s["mu_r_err"], s["mu_r_wall"], s["mu_r_wall_err"], s["D"]["mean"], s["sigma_v_over_sigma_p"]
    );
    assert_reached(&c, 20.0);
    assert!(c.values().all(|col| col.iter().all(|v| !v.is_nan())));
    assert!(min_gap > 0.1, "membranes came within {min_gap}");
    assert!(vol < 5e-3, "volume error {vol}");
}

/// The same case at the paper's Re = 0.01 for 5 t* (75 000 steps, about 45 min on one free
/// core; the issue asks for at least 5 t* there).
#[test]
#[ignore]
fn dense_viscous_suspension_at_ca_1_and_the_papers_reynolds_number_runs_five_capillary_times() {
    let (c, _) = dense_small(
        "phi04_ca1_re001",
        &[
            "capsule.capillary=1.0",
            "capsule.boussinesq=50",
            "flow.reynolds=0.01",
            "ibm.volume_constraint=true",
            "run.duration=5",
        ],
    );
    let (min_gap, vol) = (min_gap(&c), max_volume_error(&c));
    let n = c["time"].len();
    eprintln!(
        "φ = 0.4, Ca = 1, Bq = 50, Re = 0.01, 5 t*: min gap {min_gap:.3}, max volume error {vol:.2e}, mu_r {:.3} (stresslets) {:.3} (walls), <D> {:.4}",
        c["mu_r_stresslet"][n - 1], c["mu_r_wall"][n - 1], c["mean_D"][n - 1]
    );
    assert_reached(&c, 5.0);
    assert!(c.values().all(|col| col.iter().all(|v| !v.is_nan())));
    assert!(min_gap > 0.1, "membranes came within {min_gap}");
    assert!(vol < 5e-3, "volume error {vol}");
}

/// The run's last row is at `t` t* (it was not stopped early).
fn assert_reached(c: &std::collections::HashMap<String, Vec<f64>>, t: f64) {
    let last = *c["time"].last().unwrap();
    assert!(
        (last - t).abs() < 1e-6,
        "the run stopped at {last} t*, not {t}"
    );
}

/// `examples/dense_small.toml` run with the `--set` overrides `sets` (rows every 0.1 t*, no
/// snapshots) into a fresh folder `name`; its suspension.csv by column, and the folder.
fn dense_small(
    name: &str,
    sets: &[&str],
) -> (
    std::collections::HashMap<String, Vec<f64>>,
    std::path::PathBuf,
) {
    let dir = tmpdir("susp", name);
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/dense_small.toml"),
    )
    .unwrap();
    let mut args = Vec::new();
    for s in sets
        .iter()
        .chain(&["run.vtk_every=0", "run.output_every=0.1"])
    {
        args.extend(["--set", s]);
    }
    let out = run(&dir, name, &text, &args);
    (csv(&out.join("suspension.csv")), out)
}

fn min_gap(c: &std::collections::HashMap<String, Vec<f64>>) -> f64 {
    c["min_gap"].iter().copied().fold(f64::INFINITY, f64::min)
}

fn max_volume_error(c: &std::collections::HashMap<String, Vec<f64>>) -> f64 {
    c["max_volume_error"].iter().copied().fold(0.0, f64::max)
}

/// Issue 17 item 2 at the paper's Re with its two-point kernel, at the reduced size of
/// `examples/dense_small.toml`: Ca = 0.1, Bq = 50, Re = 0.01, 20 t* (30 000 steps, about
/// 25 min on one core) without an overlap, NaN or a volume error above 0.5 %, with the
/// default move and the volume constraint. Before the two-step mean (docs/validation.md §7)
/// the case stopped at 4.7 t* at scale 64 and needed scale 256.
#[test]
#[ignore]
fn dense_viscous_suspension_at_the_papers_reynolds_number_runs_twenty_capillary_times() {
    let (c, _) = dense_small(
        "phi04_re001",
        &[
            "capsule.capillary=0.1",
            "capsule.boussinesq=50",
            "flow.reynolds=0.01",
            "ibm.volume_constraint=true",
            "run.duration=20",
        ],
    );
    let (min_gap, vol) = (min_gap(&c), max_volume_error(&c));
    let n = c["time"].len();
    eprintln!(
        "φ = 0.4, Ca = 0.1, Bq = 50, Re = 0.01, 20 t*: min gap {min_gap:.3}, max volume error {vol:.2e}, mu_r {:.3} (stresslets) {:.3} (walls), <D> {:.4}",
        c["mu_r_stresslet"][n - 1], c["mu_r_wall"][n - 1], c["mean_D"][n - 1]
    );
    assert!(c.values().all(|col| col.iter().all(|v| !v.is_nan())));
    assert_reached(&c, 20.0);
    assert!(min_gap > 0.1, "membranes came within {min_gap}");
    assert!(vol < 5e-3, "volume error {vol}");
    // the two viscosities of the paper's definition agree at this Re
    let (a, b) = (c["mu_r_stresslet"][n - 1], c["mu_r_wall"][n - 1]);
    assert!(
        (a - b).abs() < 0.02 * b,
        "μ_r {a} (stresslets) against {b} (walls)"
    );
}
