//! Distributed runs (issue 8) on in-process thread ranks ([`ThreadComm`]): the decomposition,
//! halo exchange, gathered observables and checkpoints of an MPI run, checked in the default
//! test suite. Every output file of a run on 2, 3 and 4 ranks must be bitwise the serial
//! run's; a run checkpointed on 2 ranks must resume on 1 and on 4 ranks to the same files.
//! (`tests/mpi.rs` repeats the comparison through `mpirun` with the feature `mpi`.)

mod common;

use capsflow::config::{self, Precision};
use capsflow::fluid::{Fluid, Storage};
use capsflow::parallel::{self, ThreadComm};
use capsflow::sim::driver::{self, RunOptions};
use capsflow::sim::{capsule_run, run_fluid_from, Outcome};
use common::distributed::{
    assert_same, assert_same_as_serial, copy_dir, files, perturb_checkpoint, perturbed, walls,
    without_snapshots, SIZE,
};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Shear started from rest between walls, with a body force along y, so that the flow crosses
/// the slab boundaries; 300 steps, rows every 50, snapshots every 150, checkpoints every 100.
fn config(precision: &str) -> String {
    format!(
        "[domain]\nsize = [20, 12, 10]\ntau = 0.8\nboundary_z = \"walls\"\nprecision = \"{precision}\"\n\n\
         [flow]\nshear_rate = 2e-3\ninitial = \"rest\"\nbody_force = [0.0, 2e-6, 1e-7]\n\n\
         [run]\nsteps = 300\noutput_every = 50\nvtk_every = 150\ncheckpoint_every = 100\n"
    )
}

fn fresh(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("capsflow-par-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn quiet(stop_at: Option<u64>) -> RunOptions {
    RunOptions {
        quiet: true,
        stop_at,
    }
}

/// Runs the configuration on `ranks` thread ranks (1: serial) into `dir`.
fn run_on(ranks: usize, text: &str, dir: &Path, stop_at: Option<u64>) -> Outcome {
    let l = config::parse(text, "test", &[]).unwrap();
    let out = ThreadComm::run(ranks, |_| {
        run_fluid_from(&l, dir, None, &quiet(stop_at)).expect("distributed run")
    });
    out.into_iter().next().unwrap()
}

fn resume_on(ranks: usize, dir: &Path) -> Outcome {
    let out = ThreadComm::run(ranks, |_| {
        driver::resume(dir, &quiet(None)).expect("resume")
    });
    out.into_iter().next().unwrap()
}

#[test]
fn fluid_runs_on_two_three_and_four_ranks_write_bitwise_the_serial_files() {
    for precision in ["f64", "f32"] {
        let text = config(precision);
        let serial = fresh(&format!("serial-{precision}"));
        assert_eq!(run_on(1, &text, &serial, None), Outcome::Finished);
        let reference = files(&serial);
        assert!(reference.contains_key("fluid.csv") && reference.len() > 5);
        for ranks in [2, 3, 4] {
            let dir = fresh(&format!("r{ranks}-{precision}"));
            assert_eq!(run_on(ranks, &text, &dir, None), Outcome::Finished);
            assert_same_as_serial(
                &reference,
                &dir,
                SIZE,
                &format!("{precision}, {ranks} ranks"),
            );
            let _ = std::fs::remove_dir_all(&dir);
        }
        let _ = std::fs::remove_dir_all(&serial);
    }
}

#[test]
fn a_run_checkpointed_on_two_ranks_resumes_on_one_and_on_four_to_the_same_files() {
    let text = config("f64");
    let whole = fresh("whole");
    run_on(1, &text, &whole, None);
    let reference = files(&whole);
    for resume_ranks in [1, 4] {
        let dir = fresh(&format!("stopped-{resume_ranks}"));
        let out = run_on(2, &text, &dir, Some(150));
        assert!(matches!(out, Outcome::Stopped { step: 150, .. }), "{out:?}");
        assert_eq!(resume_on(resume_ranks, &dir), Outcome::Finished);
        // Snapshots mix .vti and .pvti (checked by the test above); the stop wrote one
        // checkpoint more than the uninterrupted run keeps (the last three).
        let got = without_snapshots(files(&dir));
        let want = without_snapshots(reference.clone());
        assert_same(&want, &got, &format!("resumed on {resume_ranks} ranks"));
        let _ = std::fs::remove_dir_all(&dir);
    }
    let _ = std::fs::remove_dir_all(&whole);
}

#[test]
fn a_lattice_too_thin_for_the_ranks_is_refused_with_what_fits() {
    let text = config("f64").replace("[20, 12, 10]", "[20, 5, 10]");
    let l = config::parse(&text, "test", &[]).unwrap();
    let dir = fresh("thin");
    let errs = ThreadComm::run(3, |_| {
        run_fluid_from(&l, &dir, None, &quiet(None))
            .map(|_| ())
            .unwrap_err()
            .to_string()
    });
    for e in errs {
        assert!(e.contains("at most 2 ranks"), "{e}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// 40 steps of the perturbed flow between walls with a uniform force: populations, mass,
/// momentum, extremes and wall stresses on 2–6 ranks against the serial fluid, bit for bit.
fn slabs_match_the_serial_lattice<S: Storage>(p: Precision) {
    let start = perturbed::<S>();
    let force = Some([1e-6, -2e-6, 0.0]);
    let mut serial = Fluid::<S>::new(SIZE, 0.8, walls());
    serial.set_raw_populations(&start, 0).unwrap();
    serial.force.set_uniform(force);
    let mut want = Vec::new();
    for _ in 0..40 {
        serial.step();
        want.push((serial.stats(), serial.wall_shear_stress()));
    }
    let want_pop = serial.export_populations();
    for ranks in 2..=6 {
        let got = ThreadComm::run(ranks, |_| {
            let comm = parallel::world().expect("a group of several ranks");
            let mut fl = parallel::distributed_fluid(comm, p, SIZE, 0.8, walls()).unwrap();
            fl.import_populations(&start, 0).unwrap();
            fl.force_field().set_uniform(force);
            let mut obs = Vec::new();
            for _ in 0..40 {
                fl.step();
                obs.push((fl.stats(), fl.wall_shear_stress()));
            }
            (obs, fl.export_populations())
        });
        for (rank, (obs, pop)) in got.into_iter().enumerate() {
            for (step, (a, b)) in want.iter().zip(&obs).enumerate() {
                // Bitwise: compare the bits (a NaN would differ from itself).
                let bits = |s: &capsflow::fluid::FieldStats| {
                    format!(
                        "{:?}",
                        (
                            s.mass.to_bits(),
                            s.momentum.map(f64::to_bits),
                            s.max_speed.1,
                            s.max_speed.0.to_bits(),
                            s.rho_min.1,
                            s.rho_max.1
                        )
                    )
                };
                assert_eq!(
                    bits(&a.0),
                    bits(&b.0),
                    "{ranks} ranks, rank {rank}, step {step}"
                );
                assert_eq!(
                    a.1 .0.to_bits(),
                    b.1 .0.to_bits(),
                    "{ranks} ranks, top wall"
                );
                assert_eq!(
                    a.1 .1.to_bits(),
                    b.1 .1.to_bits(),
                    "{ranks} ranks, bottom wall"
                );
            }
            if rank == 0 {
                assert!(pop == want_pop, "{ranks} ranks: populations differ");
            } else {
                assert!(pop.is_empty(), "only rank 0 gathers the populations");
            }
        }
    }
}

#[test]
fn slabs_step_bitwise_like_the_serial_lattice_in_f64_and_f32() {
    slabs_match_the_serial_lattice::<f64>(Precision::F64);
    slabs_match_the_serial_lattice::<f32>(Precision::F32);
}

#[test]
fn a_varied_flow_resumed_on_one_two_and_four_ranks_writes_the_same_files() {
    // The files and the checkpoint of step 100 from a serial run, then the checkpoint's
    // populations replaced by the perturbed flow, so the continuation varies along y.
    let text = config("f64").replace("[20, 12, 10]", &format!("{SIZE:?}"));
    let base = fresh("varied-base");
    let out = run_on(1, &text, &base, Some(100));
    assert!(matches!(out, Outcome::Stopped { step: 100, .. }), "{out:?}");
    perturb_checkpoint(&base);
    let mut results = Vec::new();
    for ranks in [1, 2, 4] {
        let dir = fresh(&format!("varied-{ranks}"));
        copy_dir(&base, &dir);
        assert_eq!(resume_on(ranks, &dir), Outcome::Finished);
        if ranks == 1 {
            results.push(files(&dir));
        } else {
            assert_same_as_serial(&results[0], &dir, SIZE, &format!("{ranks} ranks"));
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
    let _ = std::fs::remove_dir_all(&base);
}

/// Four capsules (R = 4, 720 faces, Bq = 1 so the Maxwell states matter) placed at random in
/// 24³ between walls: 0.6 t* with rows every 0.1 t*, snapshots and checkpoints every 0.3 t*.
const SUSPENSION: &str = r#"
[domain]
size = [24, 24, 24]
tau = 1.0
[flow]
reynolds = 0.1
[capsule]
radius = 4.0
mesh = 6
capillary = 0.2
boussinesq = 1.0
[suspension]
count = 4
packing = "random"
seed = 5
[run]
duration = 0.6
output_every = 0.1
vtk_every = 0.3
checkpoint_every = 0.3
"#;

/// `summary.json` without its wall-clock time (the one field that may differ between runs).
fn steady(mut f: BTreeMap<String, Vec<u8>>) -> BTreeMap<String, Vec<u8>> {
    if let Some(s) = f.get_mut("summary.json") {
        let mut v: serde_json::Value = serde_json::from_slice(s).unwrap();
        v.as_object_mut().unwrap().remove("wall_clock_s");
        *s = serde_json::to_vec_pretty(&v).unwrap();
    }
    f
}

#[test]
fn suspension_runs_on_two_and_three_ranks_write_bitwise_the_serial_files() {
    for kernel in ["two_point", "peskin4"] {
        let text = format!("{SUSPENSION}[ibm]\nkernel = \"{kernel}\"\n");
        let l = config::parse(&text, "test", &[]).unwrap();
        let run = |ranks: usize, dir: &Path| {
            ThreadComm::run(ranks, |_| {
                capsule_run::run_capsules_from(&l, dir, Path::new("."), None, &quiet(None))
                    .expect("capsule run")
            });
            steady(files(dir))
        };
        let serial = fresh(&format!("caps-serial-{kernel}"));
        let want = run(1, &serial);
        assert!(want.contains_key("capsules.csv") && want.contains_key("summary.json"));
        for ranks in [2, 3] {
            let dir = fresh(&format!("caps-{ranks}-{kernel}"));
            run(ranks, &dir);
            // The comparison reads the files again: normalise summary.json in place.
            let s = steady(files(&dir));
            std::fs::write(dir.join("summary.json"), &s["summary.json"]).unwrap();
            assert_same_as_serial(
                &want,
                &dir,
                [24, 24, 24],
                &format!("{kernel}, {ranks} ranks"),
            );
            let _ = std::fs::remove_dir_all(&dir);
        }
        let _ = std::fs::remove_dir_all(&serial);
    }
}

#[test]
fn a_capsule_across_the_periodic_and_a_rank_boundary_stays_whole_and_matches_the_serial_run() {
    // Centred on y = 0.3: it straddles the periodic boundary, which is also the boundary
    // between the last rank and rank 0, and a flow along −y (a body force between the walls)
    // carries it farther across.
    let text = r#"
[domain]
size = [24, 24, 24]
tau = 1.0
[flow]
reynolds = 0.1
body_force = [0.0, -5e-5, 0.0]
[capsule]
radius = 4.0
mesh = 6
capillary = 0.2
boussinesq = 1.0
centres = [[12.0, 0.3, 12.0]]
[ibm]
kernel = "peskin4"
[run]
duration = 1.0
output_every = 0.1
checkpoint_every = 1.0
"#;
    let l = config::parse(text, "test", &[]).unwrap();
    let mut last = Vec::new();
    for ranks in [1, 2, 3] {
        let dir = fresh(&format!("straddle-{ranks}"));
        ThreadComm::run(ranks, |_| {
            capsule_run::run_capsules_from(&l, &dir, Path::new("."), None, &quiet(None))
                .expect("capsule run")
        });
        let (_, ck) = driver::find_checkpoint(&dir).unwrap();
        let table = capsflow::io::csv::Table::read(&dir.join("capsules.csv")).unwrap();
        let (cy, dv) = (
            table.column("cy").unwrap(),
            table.column("volume_error").unwrap(),
        );
        // It moved across y = 0 and kept its volume; its nodes stay one piece (unwrapped
        // coordinates, no node a box length away from the others).
        assert!(
            cy[0] > 0.0 && *cy.last().unwrap() < -0.5,
            "{ranks} ranks: cy {cy:?}"
        );
        assert!(
            dv.iter().all(|v| v.abs() < 5e-3),
            "{ranks} ranks: dV {dv:?}"
        );
        let n = ck.positions.len() as f64;
        let c: [f64; 3] =
            std::array::from_fn(|k| ck.positions.iter().map(|p| p[k]).sum::<f64>() / n);
        let far = ck
            .positions
            .iter()
            .map(|p| ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt())
            .fold(0.0, f64::max);
        assert!(far < 8.0, "{ranks} ranks: a node {far} from the centroid");
        let state = (
            ck.positions.clone(),
            ck.maxwell.clone(),
            ck.populations.clone(),
        );
        if ranks == 1 {
            last.push(state);
        } else {
            assert!(
                state == last[0],
                "{ranks} ranks: the state differs from the serial run"
            );
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}

/// Three capsules on 1–4 thread ranks: A and B pushed against each other across the boundary
/// between the slabs of y < 12 and y ≥ 12, C pushed along −y across the periodic boundary (the
/// last rank / rank 0 boundary). Each rank must hold exactly the capsules whose centroid lies
/// in its slab, C must migrate, A and B must touch, and the gathered state must be bitwise the
/// serial one every 40 steps.
#[test]
fn capsules_are_owned_by_the_rank_of_their_centroid_migrate_and_touch_across_slabs() {
    let text = r#"
[domain]
size = [24, 24, 24]
tau = 1.0
[flow]
reynolds = 0.1
[capsule]
radius = 4.0
mesh = 6
capillary = 0.2
boussinesq = 1.0
centres = [[8.0, 7.6, 12.0], [8.0, 16.6, 12.0], [18.5, 1.5, 12.0]]
[run]
steps = 240
output_every = 240
"#;
    let l = config::parse(text, "test", &[]).unwrap();
    let d = capsflow::units::Derived::from_config(&l.config);
    type Snap = (
        Vec<[f64; 3]>,
        Vec<[f64; 3]>,
        Vec<[f64; 3]>,
        Vec<[f64; 3]>,
        Vec<f64>,
        usize,
    );
    let run = |ranks: usize| {
        ThreadComm::run(ranks, |rank| {
            let mut sys = capsule_run::build(&l, &d, Path::new(".")).unwrap();
            sys.node_force = vec![[0.0, 4e-4, 0.0], [0.0, -4e-4, 0.0], [0.0, -6e-4, 0.0]];
            let slabs = parallel::YSlabs::new(24, ranks).unwrap();
            let (mut held, mut snaps) = (Vec::new(), Vec::<Snap>::new());
            let mut wrong = Vec::new();
            for step in 1..=240 {
                sys.step().unwrap();
                let ids = sys.held();
                for (c, &id) in ids.iter().enumerate() {
                    let x = &sys.capsules.positions()[sys.capsules.node_range(c)];
                    let cy = x.iter().map(|p| p[1]).sum::<f64>() / x.len() as f64;
                    let row = (cy.rem_euclid(24.0).floor() as usize).min(23);
                    // Collected, not asserted here: a panicking rank would leave the others
                    // waiting in the next exchange.
                    if slabs.owner(row) != rank {
                        wrong.push(format!(
                            "step {step}: capsule {id} (cy {cy}) on rank {rank}"
                        ));
                    }
                }
                held.push(ids);
                if step % 40 == 0 {
                    sys.replicate();
                    snaps.push((
                        sys.capsules.positions().to_vec(),
                        sys.forces.clone(),
                        sys.velocities.clone(),
                        sys.contact_forces.clone(),
                        sys.capsules.export_viscous_state(),
                        sys.contact_stats.pairs,
                    ));
                }
            }
            (held, snaps, wrong)
        })
    };
    let serial = run(1).remove(0).1;
    assert!(
        serial.iter().any(|s| s.5 > 0),
        "A and B never touched: the test does not test contact across slabs"
    );
    for ranks in [2, 3, 4] {
        let out = run(ranks);
        let wrong: Vec<&String> = out.iter().flat_map(|o| &o.2).collect();
        assert!(wrong.is_empty(), "{ranks} ranks: {wrong:?}");
        for step in 0..240 {
            let mut all: Vec<usize> = out.iter().flat_map(|(h, _, _)| h[step].clone()).collect();
            all.sort_unstable();
            assert_eq!(
                all,
                vec![0, 1, 2],
                "{ranks} ranks, step {}: held once each",
                step + 1
            );
        }
        // C starts on rank 0 and crosses y = 0 onto the last rank.
        let (first, last) = (&out[0].0[0], &out[ranks - 1].0[239]);
        assert!(
            first.contains(&2) && last.contains(&2),
            "{ranks} ranks: capsule C did not migrate ({first:?} … {last:?})"
        );
        for (rank, (_, snaps, _)) in out.iter().enumerate() {
            for (k, (a, b)) in serial.iter().zip(snaps).enumerate() {
                assert!(
                    a == b,
                    "{ranks} ranks, rank {rank}: state at step {} differs from the serial run",
                    40 * (k + 1)
                );
            }
        }
    }
}
