//! Instability diagnosis (issue 7): each instability provoked on purpose is reported with the
//! step, the quantity, its value and limit, the cell or capsule and node, and a cause; runs
//! through the binary stop with a non-zero status, a diagnostic snapshot, and their outputs
//! so far intact.

use capsflow::config::{KernelKind, Precision};
use capsflow::fluid::ZBoundary;
use capsflow::membrane::{Capsules, MembraneParams, Mesh};
use capsflow::sim::coupled::Coupled;
use capsflow::sim::new_fluid;
use capsflow::sim::stability::{
    check_capsules, check_fluid, scan_fluid, Instability, Kind, Limits, Location, When,
};
use std::path::{Path, PathBuf};
use std::process::Command;

fn capsules(k_s: f64, radius: f64, n: usize, centres: &[[f64; 3]]) -> Capsules {
    let mut params = MembraneParams::skalak(k_s, k_s);
    params.k_v = 10.0 * k_s / radius;
    let mut caps = Capsules::new(params).unwrap();
    let t = caps
        .add_template(Mesh::icosphere(n, radius, [0.0; 3]).unwrap())
        .unwrap();
    for c in centres {
        caps.add_capsule(t, *c).unwrap();
    }
    caps
}

fn system(size: [usize; 3], caps: Capsules, kernel: KernelKind, periodic_z: bool) -> Coupled {
    let boundary = if periodic_z {
        ZBoundary::Periodic
    } else {
        ZBoundary::Walls {
            bottom: [0.0; 3],
            top: [0.0; 3],
        }
    };
    let mut fluid = new_fluid(Precision::F64, size, 1.0, boundary);
    fluid.init_rest();
    let mut sys = Coupled::new(fluid, caps, kernel, periodic_z);
    sys.capsules.compute_forces(1.0);
    sys
}

/// The message names the step, the quantity, the value, the limit, the place and a cause.
fn assert_message(e: &Instability, parts: &[&str]) {
    let m = e.to_string();
    assert!(
        m.starts_with(&format!("unstable at step {}", e.step)),
        "{m}"
    );
    assert!(m.contains("allowed:") && m.contains("Usually:"), "{m}");
    for p in parts {
        assert!(m.contains(p), "missing {p:?} in: {m}");
    }
}

#[test]
fn nan_population_is_reported_at_its_cell() {
    let size = [8, 6, 10];
    let mut fl = new_fluid(Precision::F64, size, 0.8, ZBoundary::Periodic);
    fl.init_rest();
    let mut bytes = fl.export_populations();
    let (n, idx) = (8 * 6 * 10, fl.index(5, 2, 7));
    let at = (3 * n + idx) * 8;
    bytes[at..at + 8].copy_from_slice(&f64::NAN.to_le_bytes());
    fl.import_populations(&bytes, 12).unwrap();
    let scan = scan_fluid(&*fl);
    assert_eq!(scan.max_speed, f64::INFINITY);
    assert_eq!(scan.max_speed_cell, idx);
    let e = check_fluid(&scan, fl.mass(), &Limits::default(), When::step(12)).unwrap_err();
    assert_eq!(e.kind, Kind::NonFinite);
    assert_message(&e, &["step 12", "fluid density ρ", "cell (5, 2, 7)", "k_S"]);
}

#[test]
fn density_out_of_band_from_a_strong_force_blob() {
    let size = [16, 16, 16];
    let mut fl = new_fluid(Precision::F64, size, 1.0, ZBoundary::Periodic);
    fl.init_rest();
    let m0 = fl.mass();
    // Six cells pushing towards the centre (8, 8, 8): fluid piles up there.
    let c = [8usize, 8, 8];
    for (axis, sign) in [
        (0, 1.0),
        (1, 1.0),
        (2, 1.0),
        (0, -1.0),
        (1, -1.0),
        (2, -1.0),
    ] {
        let mut p = c;
        p[axis] = (c[axis] as f64 - sign) as usize;
        let mut f = [0.0; 3];
        f[axis] = 0.3 * sign;
        let idx = fl.index(p[0], p[1], p[2]);
        fl.force_field().add(idx, f);
    }
    let lim = Limits::default();
    let mut failure = None;
    for step in 1..=200 {
        fl.step();
        if let Err(e) = check_fluid(&scan_fluid(&*fl), m0, &lim, When::step(step)) {
            failure = Some(e);
            break;
        }
    }
    let e = failure.expect("the force blob never left the density band");
    assert_eq!(e.kind, Kind::Density, "{e}");
    assert!((e.value - 1.0).abs() > 0.1, "{e}");
    let Location::Cell { x, y, z, .. } = e.location else {
        panic!("{e}")
    };
    let dist = [x, y, z]
        .iter()
        .zip(c)
        .map(|(&a, b)| (a as f64 - b as f64).abs())
        .fold(0.0, f64::max);
    assert!(dist <= 2.0, "density extreme far from the blob: {e}");
    assert_message(&e, &["density ρ", "0.9 ≤ ρ ≤ 1.1", "cell ("]);
    eprintln!("{e}");
}

/// A staggered momentum mode (u_x alternating in sign from plane to plane along x, uniform
/// across) is an invariant of the lattice Boltzmann step up to its sign, whatever the relaxation
/// time: streaming moves each population with c_x = ±1 one plane, flipping its sign in the
/// alternating sum, and the collision conserves momentum. So after 40 steps the mode keeps its
/// amplitude to round-off at τ = 0.8 and 1, on a uniform flow, while a shear wave of the same
/// size decays as exp(−ν k² t). The check stops a flow in which the mode exceeds 5 % of the
/// largest speed, and passes it at 1 %.
#[test]
fn a_staggered_momentum_mode_is_undamped_and_stops_the_run() {
    use capsflow::lattice::{equilibrium_shifted, Q};
    let size = [16, 8, 8];
    let n = 16 * 8 * 8;
    let set = |fl: &mut Box<dyn capsflow::solver::FluidSolver>,
               u: &dyn Fn(usize, usize) -> [f64; 3]| {
        let mut bytes = fl.export_populations();
        for z in 0..8 {
            for y in 0..8 {
                for x in 0..16 {
                    let idx = fl.index(x, y, z);
                    let f = equilibrium_shifted(0.0, u(x, y));
                    for (i, v) in f.iter().enumerate().take(Q) {
                        let at = (i * n + idx) * 8;
                        bytes[at..at + 8].copy_from_slice(&v.to_le_bytes());
                    }
                }
            }
        }
        fl.import_populations(&bytes, 0).unwrap();
    };
    let alt = |x: usize| if x.is_multiple_of(2) { 1.0 } else { -1.0 };
    for tau in [0.8, 1.0] {
        let mut fl = new_fluid(Precision::F64, size, tau, ZBoundary::Periodic);
        set(&mut fl, &|x, _| [1e-3 * alt(x), 1e-2, 0.0]);
        let s0 = scan_fluid(&*fl).staggered;
        assert_eq!(s0.1, 0);
        assert!((s0.0 / 1e-3 - 1.0).abs() < 1e-12, "{s0:?}");
        for _ in 0..40 {
            fl.step();
        }
        let s = scan_fluid(&*fl);
        assert!(
            (s.staggered.0 / s0.0 - 1.0).abs() < 1e-9,
            "τ = {tau}: {:?}",
            s.staggered
        );
        let e = check_fluid(&s, fl.mass(), &Limits::default(), When::step(40)).unwrap_err();
        assert_eq!(e.kind, Kind::StaggeredMode, "{e}");
        assert!((e.value - 0.0995).abs() < 1e-3, "{e}");
        assert_message(
            &e,
            &[
                "staggered momentum mode along x",
                "the whole lattice",
                "peskin4",
            ],
        );
        // a shear wave u_x = A sin(2π y / 8) of the same amplitude decays
        set(&mut fl, &|_, y| {
            [
                1e-3 * (std::f64::consts::TAU * y as f64 / 8.0).sin(),
                1e-2,
                0.0,
            ]
        });
        let before = scan_fluid(&*fl).max_speed;
        for _ in 0..40 {
            fl.step();
        }
        let nu = (tau - 0.5) / 3.0;
        let k = std::f64::consts::TAU / 8.0;
        let after = scan_fluid(&*fl);
        let amp = (after.max_speed.powi(2) - 1e-4).max(0.0).sqrt();
        assert!(before > 1e-2 && after.staggered.0 < 1e-15, "{after:?}");
        assert!(
            amp < 1e-3 * (-nu * k * k * 40.0).exp() * 1.2,
            "τ = {tau}: shear wave {amp}"
        );
        // at 1 % of the largest speed the check passes
        set(&mut fl, &|x, _| [1e-4 * alt(x), 1e-2, 0.0]);
        assert!(check_fluid(
            &scan_fluid(&*fl),
            fl.mass(),
            &Limits::default(),
            When::step(0)
        )
        .is_ok());
    }
    // along an odd axis there is no such mode: a uniform flow there is not reported
    let mut fl = new_fluid(Precision::F64, [7, 6, 5], 1.0, ZBoundary::Periodic);
    fl.init_uniform([1e-2, 0.0, 1e-2]);
    let s = scan_fluid(&*fl);
    assert_eq!(s.staggered.0, 0.0, "{:?}", s.staggered);
}

#[test]
fn mass_drift_is_reported() {
    let mut fl = new_fluid(Precision::F64, [6, 6, 6], 1.0, ZBoundary::Periodic);
    fl.init_rest();
    let scan = scan_fluid(&*fl);
    let e = check_fluid(
        &scan,
        scan.mass * (1.0 + 1e-4),
        &Limits::default(),
        When::step(3),
    )
    .unwrap_err();
    assert_eq!(e.kind, Kind::MassDrift);
    assert_message(&e, &["total mass", "the whole lattice", "1e-6"]);
}

#[test]
fn volume_error_of_an_inflated_capsule() {
    let mut sys = system(
        [20, 20, 20],
        capsules(1e-3, 4.0, 4, &[[9.5, 9.5, 9.5]]),
        KernelKind::TwoPoint,
        false,
    );
    for p in sys.capsules.positions_mut() {
        for v in p.iter_mut() {
            *v = 9.5 + 1.1 * (*v - 9.5);
        }
    }
    sys.capsules.compute_forces(1.0);
    let e = check_capsules(&sys, &Limits::default(), When::step(40)).unwrap_err();
    assert_eq!(e.kind, Kind::VolumeError);
    assert!((e.value - 0.331).abs() < 1e-9, "{}", e.value);
    assert_message(
        &e,
        &["volume error", "capsule 0", "0.05", "Ca too small", "E_M"],
    );
}

#[test]
fn node_pushed_through_the_wall_leaves_the_fluid() {
    // A capsule 2.5 above the bottom wall pushed down by a force on every node: the wall
    // repulsion cannot hold it, and the 4-point kernel's stencil reaches below plane 0.
    let mut sys = system(
        [16, 16, 16],
        capsules(1e-3, 3.0, 4, &[[7.5, 7.5, 5.5]]),
        KernelKind::Peskin4,
        false,
    );
    sys.node_force = vec![[0.0, 0.0, -5e-3]];
    let mut failure = None;
    for step in 1..=2000 {
        if let Err(e) = sys.checked_step(When::step(step)) {
            failure = Some(e);
            break;
        }
    }
    let e = failure.expect("the capsule never left the fluid");
    assert_eq!(e.kind, Kind::NodeOutside, "{e}");
    assert!(e.value < 1.0, "{e}");
    let Location::Node {
        capsule, position, ..
    } = e.location
    else {
        panic!("{e}")
    };
    assert_eq!(capsule, 0);
    assert_eq!(position[2], e.value);
    assert_message(
        &e,
        &[
            "membrane node height z",
            "capsule 0, node",
            "Peskin4",
            "wall",
        ],
    );
    eprintln!("{e}");
}

#[test]
fn non_finite_node_is_reported_before_the_step() {
    let mut sys = system(
        [16, 16, 16],
        capsules(1e-3, 3.0, 3, &[[7.5, 7.5, 7.5]]),
        KernelKind::TwoPoint,
        false,
    );
    let r = sys.capsules.node_range(0);
    sys.capsules.positions_mut()[r.start + 17][1] = f64::NAN;
    let e = sys.checked_step(When::step(5)).unwrap_err();
    assert_eq!(e.kind, Kind::NonFinite);
    assert_message(&e, &["membrane node coordinate", "capsule 0, node 17"]);
}

#[test]
fn interpenetrating_capsules_are_an_overlap_also_across_the_periodic_boundary() {
    let lim = Limits::default();
    // 4 apart with R = 3: each reaches 2 into the other.
    for (a, b) in [
        ([6.0, 6.0, 6.0], [10.0, 6.0, 6.0]),
        ([1.0, 6.0, 6.0], [17.0, 6.0, 6.0]),
    ] {
        let sys = system(
            [20, 12, 12],
            capsules(1e-3, 3.0, 4, &[a, b]),
            KernelKind::TwoPoint,
            true,
        );
        let e = check_capsules(&sys, &lim, When::step(7)).unwrap_err();
        assert_eq!(e.kind, Kind::Overlap, "{e}");
        assert!((e.value.abs() - 1.0).abs() < 1e-6, "winding {}", e.value);
        let Location::Inside {
            capsule,
            position,
            other,
            ..
        } = e.location
        else {
            panic!("{e}")
        };
        assert_eq!((capsule, other), (0, 1));
        let centre = if other == 1 { b } else { a };
        let mut dx = position[0] - centre[0];
        dx -= 20.0 * (dx / 20.0).round();
        let r =
            (dx.powi(2) + (position[1] - centre[1]).powi(2) + (position[2] - centre[2]).powi(2))
                .sqrt();
        assert!(r < 3.0, "named node is {r} from the other centre");
        assert_message(&e, &["inside capsule 1", "capsule 0, node", "contact"]);
    }
    // Apart: no overlap.
    let sys = system(
        [20, 12, 12],
        capsules(1e-3, 3.0, 4, &[[5.0, 6.0, 6.0], [12.0, 6.0, 6.0]]),
        KernelKind::TwoPoint,
        true,
    );
    assert!(check_capsules(&sys, &lim, When::step(7)).is_ok());
}

#[test]
fn nodes_closer_than_the_gap_limit_are_reported_as_a_pair() {
    // Capsule 1 is capsule 0 shifted by 2v + 0.02 v̂ (v = the node farthest in +x): its node
    // −v then sits 0.02 from node v of capsule 0, and no node is inside the other capsule.
    let mesh = Mesh::icosphere(4, 3.0, [0.0; 3]).unwrap();
    let (k, v) = mesh
        .vertices
        .iter()
        .enumerate()
        .max_by(|a, b| a.1[0].total_cmp(&b.1[0]))
        .map(|(k, v)| (k, *v))
        .unwrap();
    let len = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let a = [8.0, 8.0, 8.0];
    let b: [f64; 3] = std::array::from_fn(|i| a[i] + v[i] * (2.0 + 0.02 / len));
    let sys = system(
        [24, 16, 16],
        capsules(1e-3, 3.0, 4, &[a, b]),
        KernelKind::TwoPoint,
        true,
    );
    let e = check_capsules(&sys, &Limits::default(), When::step(9)).unwrap_err();
    assert_eq!(e.kind, Kind::ContactGap, "{e}");
    assert!((e.value - 0.02).abs() < 1e-9, "{}", e.value);
    let Location::Pair {
        capsule,
        node,
        other,
        ..
    } = e.location
    else {
        panic!("{e}")
    };
    assert_eq!((capsule, node, other), (0, k, 1));
    assert_message(
        &e,
        &["distance between nodes", "0.05 Δx", "capsule 1, node"],
    );
    let off = Limits {
        min_gap: 0.0,
        ..Default::default()
    };
    assert!(check_capsules(&sys, &off, When::step(9)).is_ok());
}

// ---- through the binary -------------------------------------------------------------------

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("capsflow-stab-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn run(config: &str, dir: &Path) -> std::process::Output {
    std::fs::write(dir.join("c.toml"), config).unwrap();
    Command::new(env!("CARGO_BIN_EXE_capsflow"))
        .arg("run")
        .arg(dir.join("c.toml"))
        .arg("--out")
        .arg(dir.join("out"))
        .arg("--quiet")
        .output()
        .unwrap()
}

/// Every row of a CSV is whole (as many numeric fields as the header), steps never decrease.
fn csv_rows(path: &Path) -> Vec<Vec<f64>> {
    let text = std::fs::read_to_string(path).unwrap();
    assert!(text.ends_with('\n'), "torn last line in {}", path.display());
    let mut lines = text.lines();
    let n = lines.next().unwrap().split(',').count();
    let rows: Vec<Vec<f64>> = lines
        .map(|l| {
            let v: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
            assert_eq!(v.len(), n, "torn row {l:?}");
            v
        })
        .collect();
    assert!(rows.windows(2).all(|w| w[0][0] <= w[1][0]));
    rows
}

fn diagnostic(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("out/diagnostic/diagnostic.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

#[test]
fn binary_fluid_run_stops_at_the_mach_limit_with_a_snapshot() {
    // U_w = 0.2 (wall Mach 0.35, allowed by allow_high_mach): the Couette profile exceeds
    // |u|/c_s = 0.3 next to the walls at step 0.
    let dir = tmp("mach");
    let o = run(
        "[domain]\nsize = [8, 6, 10]\ntau = 0.8\n[flow]\nshear_rate = 0.04\nallow_high_mach = true\n\
         [run]\nsteps = 50\noutput_every = 10\n",
        &dir,
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    for p in [
        "unstable at step 0",
        "local Mach number",
        "cell (",
        "≤ 0.3",
        "wall speed",
        "diagnostic snapshot",
    ] {
        assert!(err.contains(p), "missing {p:?} in {err}");
    }
    let j = diagnostic(&dir);
    assert_eq!(j["instability"]["kind"], "mach");
    assert_eq!(j["instability"]["step"], 0);
    assert!(j["instability"]["value"].as_f64().unwrap() > 0.3);
    assert!(dir.join("out/diagnostic/fluid.vti").exists());
    let rows = csv_rows(&dir.join("out/fluid.csv"));
    assert_eq!(rows.len(), 1);
    // A later healthy run into the same folder removes the stale diagnostic.
    let o = run(
        "[domain]\nsize = [8, 6, 10]\ntau = 0.8\n[flow]\nshear_rate = 1e-3\n\
         [run]\nsteps = 5\noutput_every = 5\n",
        &dir,
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!dir.join("out/diagnostic").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn binary_capsule_run_with_too_stiff_a_membrane_stops_with_its_rows_intact() {
    // Ca = 0.002 at Re = 0.1, R = 3: k_S = γ̇Rμ/Ca ≈ 0.46 in lattice units (t* ≈ 1 step), far
    // too stiff for the explicit time step.
    let dir = tmp("stiff");
    let o = run(
        "[domain]\nsize = [16, 16, 16]\n[flow]\nreynolds = 0.1\n[capsule]\nradius = 3.0\nmesh = 4\n\
         capillary = 0.002\n[run]\nsteps = 600\noutput_every = 10\nvtk_every = 50\n",
        &dir,
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("unstable at step") && err.contains("(t/t* = "),
        "{err}"
    );
    assert!(
        err.contains("Usually:") && err.contains("diagnostic snapshot"),
        "{err}"
    );
    let j = diagnostic(&dir);
    let step = j["instability"]["step"].as_u64().unwrap();
    eprintln!("{err}");
    for f in ["fluid.vti", "membranes.vtp"] {
        assert!(dir.join("out/diagnostic").join(f).exists(), "{f}");
    }
    let rows = csv_rows(&dir.join("out/capsules.csv"));
    assert!(rows.len() >= 2, "{} rows", rows.len());
    let last = rows.last().unwrap()[0] as u64;
    assert!(
        last <= step,
        "row of step {last} after the failure at {step}"
    );
    let fluid = csv_rows(&dir.join("out/fluid.csv"));
    assert!(fluid.len() >= rows.len());
    // The VTK series are whole and list only snapshots that exist, none after the failure.
    for series in ["fluid.pvd", "membranes.pvd"] {
        let text = std::fs::read_to_string(dir.join("out").join(series)).unwrap();
        assert!(text.trim_end().ends_with("</VTKFile>"), "{series}: {text}");
        let files: Vec<&str> = text
            .split("file=\"")
            .skip(1)
            .map(|r| r.split('"').next().unwrap())
            .collect();
        assert!(!files.is_empty(), "{series}");
        for f in files {
            assert!(
                dir.join("out").join(f).exists(),
                "{series} lists missing {f}"
            );
            let n: u64 = f
                .trim_end_matches(|c: char| !c.is_ascii_digit())
                .rsplit('_')
                .next()
                .unwrap()
                .parse()
                .unwrap();
            assert!(
                n <= step,
                "{series} lists {f} after the failure at step {step}"
            );
        }
    }
}

/// A failing state whose viscous tension alternates between faces is diagnosed as the face
/// mode of the membrane viscosity (with the remedies), a smooth one is not, and without
/// viscous tension there is nothing to say.
#[test]
fn a_face_alternating_viscous_tension_is_diagnosed_as_the_face_mode() {
    use capsflow::sim::stability::face_mode_diagnosis;
    let k_s = 1e-3;
    let mut params = MembraneParams::skalak(k_s, k_s);
    params.mu_m = 1.0;
    params.e_m = Some(0.3);
    let mut caps = Capsules::new(params).unwrap();
    let t = caps
        .add_template(Mesh::icosphere(8, 5.0, [0.0; 3]).unwrap())
        .unwrap();
    caps.add_capsule(t, [8.0, 8.0, 8.0]).unwrap();
    let mut sys = system([16, 16, 16], caps, KernelKind::TwoPoint, false);
    // no viscous stress yet
    assert_eq!(face_mode_diagnosis(&sys), None);
    let base = sys.capsules.export_viscous_state();
    // S_M per face (reference frame): the same isotropic stress everywhere, or its sign
    // flipped at random from face to face
    let with = |sign: &dyn Fn(usize) -> f64| -> Vec<f64> {
        base.chunks(6)
            .enumerate()
            .flat_map(|(f, s)| {
                let a = 1e-3 * sign(f);
                [a, 0.0, a, s[3], s[4], s[5]]
            })
            .collect()
    };
    sys.capsules.import_viscous_state(&with(&|_| 1.0)).unwrap();
    assert_eq!(face_mode_diagnosis(&sys), None);
    let flip = |f: usize| if (f * 2654435761) % 7 < 3 { -1.0 } else { 1.0 };
    sys.capsules.import_viscous_state(&with(&flip)).unwrap();
    let d = face_mode_diagnosis(&sys).expect("an alternating tension");
    for part in [
        "face-mode ratio r = ",
        "face-scale mode",
        "ibm.self_mobility_scale (now 1)",
    ] {
        assert!(d.contains(part), "missing {part:?} in: {d}");
    }
}

/// The face mode of dense viscous suspensions and its cure, in the default suite: the dense
/// Bq = 50 box (`examples/dense_small.toml`, 85 capsules at φ = 0.4, Ca = 1) with the small
/// self-mobility scale 4, where the mode grows fastest (it e-folds in about 0.1/m steps, m the
/// self-mobility). With the one-step velocity (`ibm.two_step_mean = false`, the scheme before
/// 2026-12-22) the run stops by the mode at step 450 (measured): the density or Mach stop's
/// message carries the diagnosis, naming the two-step mean, and so does `diagnostic.json`.
/// With the two-step mean (the default) the same run goes on to its 750 steps with the
/// membranes apart and the two relative viscosities agreeing (measured: it runs 1 t*, 3000
/// steps, with μ_r 3.445 from the stresslets and 3.456 from the walls). About a minute on
/// two cores.
#[test]
fn dense_viscous_suspension_face_mode_comes_with_the_one_step_velocity_and_not_with_the_two_step_mean(
) {
    let config = |mean: bool| {
        let c = include_str!("../examples/dense_small.toml")
            .replace("capillary = 0.2", "capillary = 1.0")
            .replace("boussinesq = 0.0", "boussinesq = 50.0")
            .replace(
                "kernel = \"two_point\"",
                &format!(
                    "kernel = \"two_point\"\nself_mobility_scale = 4.0\ntwo_step_mean = {mean}"
                ),
            )
            .replace("duration = 4.0", "duration = 0.25")
            .replace("vtk_every = 1.0", "vtk_every = 0.0");
        assert!(c.contains("two_step_mean") && c.contains("boussinesq = 50.0"));
        c
    };
    let dir = tmp("face_mode");
    let o = run(&config(false), &dir);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    for p in [
        "unstable at step",
        "face-mode ratio r = ",
        "face-scale mode",
        "ibm.two_step_mean = true",
        "(now 4",
    ] {
        assert!(err.contains(p), "missing {p:?} in {err}");
    }
    let j = diagnostic(&dir);
    let d = j["instability"]["diagnosis"].as_str().unwrap();
    assert!(d.contains("face-scale mode"), "{d}");

    let dir = tmp("face_mode_mean");
    let o = run(&config(true), &dir);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rows = csv_rows(&dir.join("out/suspension.csv"));
    let text = std::fs::read_to_string(dir.join("out/suspension.csv")).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let last = rows.last().unwrap();
    assert_eq!(last[col("step")], 750.0);
    let gap = rows
        .iter()
        .map(|r| r[col("min_gap")])
        .fold(f64::INFINITY, f64::min);
    assert!(gap > 0.8, "membranes came within {gap}");
    let (a, b) = (last[col("mu_r_stresslet")], last[col("mu_r_wall")]);
    assert!(
        (a - b).abs() < 0.03 * b,
        "μ_r {a} (stresslets) against {b} (walls)"
    );
}

#[test]
fn stability_limits_are_configurable_and_range_checked() {
    let base = "[domain]\nsize = [8, 6, 10]\n[flow]\nshear_rate = 1e-3\n[run]\nsteps = 5\noutput_every = 5\n";
    let l = capsflow::config::parse(
        &format!("{base}[stability]\nmax_mach = 0.5\n"),
        "t.toml",
        &[],
    )
    .unwrap();
    assert_eq!(l.config.stability.max_mach, 0.5);
    assert_eq!(
        l.config.stability.density_band,
        Limits::default().density_band
    );
    let e = capsflow::config::parse(
        &format!("{base}[stability]\ndensity_band = 2.0\n"),
        "t.toml",
        &[],
    )
    .unwrap_err()
    .0;
    assert!(
        e.contains("stability.density_band") && e.contains("line 9") && e.contains("(0, 1)"),
        "{e}"
    );
    let e = capsflow::config::parse(base, "t.toml", &["stability.mach=0.2".into()])
        .unwrap_err()
        .0;
    assert!(e.contains("stability.mach") && e.contains("--set"), "{e}");
}
