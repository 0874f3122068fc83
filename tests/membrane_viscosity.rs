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

/// Where the explicit step is stable (E_M/k_S = 18, the explicit move's automatic spring here)
/// the semi-implicit move at its default scale 1 with the two-step mean gives the same capsule:
/// D and θ of the last fifth of 4 t* within 1 % (measured 0.53 % and 0.02 % at scale 64 without
/// the mean, 0.1 % and 0.02 % at scale 16 over 16 t*: the slip the move allows, m·|Δφ_v| per
/// step, grows with the scale).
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
            (a - b).abs() < 1e-2 * a.abs(),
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

mod at_rest {
    use capsflow::config::{KernelKind, Precision};
    use capsflow::fluid::ZBoundary;
    use capsflow::membrane::self_mobility::ViscousMove;
    use capsflow::membrane::{Capsules, MembraneParams, Mesh};
    use capsflow::sim::coupled::Coupled;
    use capsflow::sim::new_fluid;

    /// A capsule at rest in fluid at rest (walls at rest), its membrane's moduli those of
    /// Ca, Bq at Re (τ = 1, k_V = 10 k_S/R), its nodes displaced by noise of 0.02 Δx.
    #[derive(Clone, Copy, Debug)]
    pub struct Case {
        pub radius: f64,
        pub mesh: usize,
        pub box_size: usize,
        pub reynolds: f64,
        pub capillary: f64,
        pub boussinesq: f64,
        /// E_M/k_S.
        pub spring: f64,
        pub kernel: KernelKind,
        pub viscous_move: ViscousMove,
    }

    impl Case {
        /// The quick capsule's membrane (R = 5, 1280 faces, 32³, Re = 0.05, Ca = 0.2, Bq = 50).
        pub fn quick(spring: f64, viscous_move: ViscousMove) -> Self {
            Case {
                radius: 5.0,
                mesh: 8,
                box_size: 32,
                reynolds: 0.05,
                capillary: 0.2,
                boussinesq: 50.0,
                spring,
                kernel: KernelKind::TwoPoint,
                viscous_move,
            }
        }
    }

    /// What a run of [`roughness`] saw.
    pub struct Outcome {
        /// The mesh-scale roughness (RMS change of the umbrella Laplacian x_i − ⟨x_j⟩ against
        /// the unperturbed sphere) every `every` steps; ∞ once a node left the fluid.
        pub roughness: Vec<f64>,
        /// Most iterations of a semi-implicit move.
        pub iterations: usize,
        /// E_M in lattice units and over μ.
        pub e_m: f64,
    }

    pub fn roughness(c: Case, steps: usize, every: usize) -> Outcome {
        let mu = 1.0 / 6.0;
        let radius = c.radius;
        let shear = c.reynolds * mu / (radius * radius);
        let k_s = mu * shear * radius / c.capillary;
        let mut p = MembraneParams::skalak(k_s, k_s);
        p.k_v = 10.0 * k_s / radius;
        p.mu_m = c.boussinesq * mu * radius;
        p.e_m = Some(c.spring * k_s);
        let mut caps = Capsules::new(p).unwrap();
        let mesh = Mesh::icosphere(c.mesh, radius, [0.0; 3]).unwrap();
        let faces = mesh.faces.clone();
        let t = caps.add_template(mesh).unwrap();
        let mid = c.box_size as f64 / 2.0 - 0.5;
        caps.add_capsule(t, [mid; 3]).unwrap();
        let x0 = caps.positions().to_vec();
        let n = x0.len();
        let mut nb: Vec<Vec<usize>> = vec![Vec::new(); n];
        for f in &faces {
            for k in 0..3 {
                let (a, b) = (f[k] as usize, f[(k + 1) % 3] as usize);
                if !nb[a].contains(&b) {
                    nb[a].push(b);
                    nb[b].push(a);
                }
            }
        }
        let lap = |x: &[[f64; 3]]| -> Vec<[f64; 3]> {
            (0..n)
                .map(|i| {
                    let m = nb[i].len() as f64;
                    std::array::from_fn(|a| {
                        x[i][a] - nb[i].iter().map(|&j| x[j][a]).sum::<f64>() / m
                    })
                })
                .collect()
        };
        let l0 = lap(&x0);
        let mut state = 12345u64;
        for x in caps.positions_mut() {
            for v in x.iter_mut() {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                *v += 0.02 * ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5);
            }
        }
        // the Maxwell history starts at the perturbed shape
        caps.reset_viscous_history();
        let boundary = ZBoundary::Walls {
            bottom: [0.0; 3],
            top: [0.0; 3],
        };
        let mut fluid = new_fluid(Precision::F64, [c.box_size; 3], 1.0, boundary);
        fluid.init_rest();
        let mut sys = Coupled::new(fluid, caps, c.kernel, false);
        sys.viscous_move = c.viscous_move;
        let mut out = Vec::new();
        for s in 0..=steps {
            if s % every == 0 {
                let l = lap(sys.capsules.positions());
                let r2: f64 = l
                    .iter()
                    .zip(&l0)
                    .map(|(a, b)| (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>())
                    .sum();
                out.push((r2 / n as f64).sqrt());
            }
            if s < steps && sys.step().is_err() {
                out.push(f64::INFINITY);
                break;
            }
        }
        Outcome {
            roughness: out,
            iterations: sys.move_stats.max_iterations,
            e_m: c.spring * k_s,
        }
    }
}

/// Exploration (run by hand): the roughness history at rest. `ROUGH="E:s1,s2/i;E2:..."` lists
/// springs E_M/k_S and self-mobility scales (0: explicit), optionally with a most iterations, `ROUGH_STEPS` the steps,
/// `ROUGH_CASE=paper` the paper's R = 8, 2420 faces, Re = 0.01 (64³) instead of the quick one.
#[test]
#[ignore]
fn viscous_membrane_at_rest_roughness_table() {
    use capsflow::membrane::self_mobility::ViscousMove;
    let table: Vec<(f64, Vec<String>)> = std::env::var("ROUGH")
        .map(|v| {
            v.split(';')
                .map(|p| {
                    let mut it = p.split(':');
                    let e = it.next().unwrap().parse().unwrap();
                    let s = it.next().unwrap().split(',');
                    (e, s.map(|x| x.to_string()).collect())
                })
                .collect()
        })
        .unwrap_or_else(|_| vec![(72.0, vec!["0".into(), "4".into()])]);
    let steps: usize = std::env::var("ROUGH_STEPS")
        .map(|v| v.parse().unwrap())
        .unwrap_or(2000);
    let paper = std::env::var("ROUGH_CASE").is_ok_and(|v| v == "paper");
    for (spring, scales) in table {
        for s in &scales {
            // "scale" or "scale/iterations"; "0": explicit
            let mut it = s.split('/');
            let scale: f64 = it.next().unwrap().parse().unwrap();
            let iterations = it.next().map_or(200, |v| v.parse().unwrap());
            let mv = if scale == 0.0 {
                ViscousMove::Explicit
            } else {
                ViscousMove::SelfMobility {
                    scale,
                    iterations,
                    tolerance: capsflow::membrane::self_mobility::TOLERANCE,
                    two_step_mean: true,
                }
            };
            let mut c = at_rest::Case::quick(spring, mv);
            if paper {
                (c.radius, c.mesh, c.box_size, c.reynolds) = (8.0, 11, 48, 0.01);
            }
            let t = std::time::Instant::now();
            let o = at_rest::roughness(c, steps, steps / 8);
            println!(
                "E_M/k_S {spring:6} (E_M/μ {:.3}) {mv:?}: {} | {} iterations, {:.1} s",
                o.e_m * 6.0,
                o.roughness
                    .iter()
                    .map(|v| format!("{v:.2e}"))
                    .collect::<Vec<_>>()
                    .join(" "),
                o.iterations,
                t.elapsed().as_secs_f64()
            );
        }
    }
}
