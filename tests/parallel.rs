//! Distributed runs (issue 8) on in-process thread ranks ([`ThreadComm`]): the decomposition,
//! halo exchange, gathered observables and checkpoints of an MPI run, checked in the default
//! test suite. Every output file of a run on 2, 3 and 4 ranks must be bitwise the serial
//! run's; a run checkpointed on 2 ranks must resume on 1 and on 4 ranks to the same files.
//! (`tests/mpi.rs` repeats the comparison through `mpirun` with the feature `mpi`.)

mod common;

use capsflow::config::{self, Precision};
use capsflow::fluid::{Fluid, Storage, ZBoundary};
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

/// The configuration `text` with `domain.blocks` set (its `[domain]` table comes first).
fn with_blocks(text: &str, blocks: Option<[usize; 3]>) -> String {
    match blocks {
        Some(b) => text.replacen("[domain]\n", &format!("[domain]\nblocks = {b:?}\n"), 1),
        None => text.to_string(),
    }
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
        strict: false,
        device: None,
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
        // y-slabs, z-slabs (the walls on some ranks only) and 2 x 2 blocks. The serial run
        // reads the same configuration (`domain.blocks` is ignored there) so that the
        // resolved configuration and the checkpoints carry the same text.
        for blocks in [None, Some([1, 1, 3]), Some([1, 2, 2])] {
            let text = with_blocks(&config(precision), blocks);
            let serial = fresh(&format!("serial-{blocks:?}-{precision}"));
            assert_eq!(run_on(1, &text, &serial, None), Outcome::Finished);
            let reference = files(&serial);
            assert!(reference.contains_key("fluid.csv") && reference.len() > 5);
            let ranks: &[usize] = match blocks {
                None => &[2, 3, 4],
                Some([_, by, bz]) => &[by * bz],
            };
            for &ranks in ranks {
                let dir = fresh(&format!("r{ranks}-{blocks:?}-{precision}"));
                assert_eq!(run_on(ranks, &text, &dir, None), Outcome::Finished);
                assert_same_as_serial(
                    &reference,
                    &dir,
                    SIZE,
                    &format!("{precision}, {ranks} ranks, blocks {blocks:?}"),
                );
                let _ = std::fs::remove_dir_all(&dir);
            }
            let _ = std::fs::remove_dir_all(&serial);
        }
    }
}

#[test]
fn a_run_checkpointed_on_two_ranks_resumes_on_one_four_and_eight_to_the_same_files() {
    let text = config("f64");
    let whole = fresh("whole");
    run_on(1, &text, &whole, None);
    let reference = files(&whole);
    // On 8 ranks the automatic split of 20 × 12 × 10 is 4 x 2 blocks.
    for resume_ranks in [1, 4, 8] {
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

/// The error every one of `ranks` thread ranks gets for a fluid run of `text`.
fn errors_on(ranks: usize, text: &str, dir: &Path) -> Vec<String> {
    let l = config::parse(text, "test", &[]).unwrap();
    ThreadComm::run(ranks, |_| {
        run_fluid_from(&l, dir, None, &quiet(None))
            .map(|_| ())
            .unwrap_err()
            .to_string()
    })
}

#[test]
fn a_lattice_too_thin_for_the_ranks_is_refused_with_what_fits() {
    let dir = fresh("thin");
    // 5 rows in 3 requested y-slabs.
    let text = with_blocks(
        &config("f64").replace("[20, 12, 10]", "[20, 5, 10]"),
        Some([1, 3, 1]),
    );
    for e in errors_on(3, &text, &dir) {
        assert!(e.contains("at most 2 ranks along y"), "{e}");
    }
    // Too many ranks for any split: the error says how many fit.
    let text = config("f64").replace("[20, 12, 10]", "[20, 3, 3]");
    for e in errors_on(2, &text, &dir) {
        assert!(e.contains("cannot be split between 2 ranks"), "{e}");
        assert!(e.contains("use at most 1 ranks"), "{e}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// 40 steps of the perturbed flow between walls (or periodic in z) with a uniform force:
/// populations, mass, momentum, extremes and wall stresses on 2–6 ranks, in y-slabs, z-slabs
/// and 2D blocks, against the serial fluid, bit for bit.
fn slabs_match_the_serial_lattice<S: Storage>(p: Precision, boundary: ZBoundary) {
    let start = perturbed::<S>();
    let force = Some([1e-6, -2e-6, 0.0]);
    let mut serial = Fluid::<S>::new(SIZE, 0.8, boundary);
    serial.set_raw_populations(&start, 0).unwrap();
    serial.force.set_uniform(force);
    let mut want = Vec::new();
    for _ in 0..40 {
        serial.step();
        want.push((serial.stats(), serial.wall_shear_stress()));
    }
    let want_pop = serial.export_populations();
    let splits = [
        (2, None),
        (3, None),
        (4, None),
        (5, None),
        (6, None),
        (2, Some([1, 1, 2])),
        (4, Some([1, 1, 4])),
        (4, Some([1, 2, 2])),
        (6, Some([1, 3, 2])),
        (6, Some([1, 2, 3])),
    ];
    for (ranks, blocks) in splits {
        let got = ThreadComm::run(ranks, |_| {
            let comm = parallel::world().expect("a group of several ranks");
            let mut fl = parallel::distributed_fluid(comm, p, SIZE, 0.8, boundary, blocks).unwrap();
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
                let what = format!("{boundary:?}, {ranks} ranks, blocks {blocks:?}, rank {rank}");
                assert_eq!(bits(&a.0), bits(&b.0), "{what}, step {step}");
                assert_eq!(a.1 .0.to_bits(), b.1 .0.to_bits(), "{what}, top wall");
                assert_eq!(a.1 .1.to_bits(), b.1 .1.to_bits(), "{what}, bottom wall");
            }
            if rank == 0 {
                assert!(
                    pop == want_pop,
                    "{boundary:?}, {ranks} ranks, blocks {blocks:?}: populations differ"
                );
            } else {
                assert!(pop.is_empty(), "only rank 0 gathers the populations");
            }
        }
    }
}

#[test]
fn blocks_step_bitwise_like_the_serial_lattice_in_f64_and_f32() {
    slabs_match_the_serial_lattice::<f64>(Precision::F64, walls());
    slabs_match_the_serial_lattice::<f32>(Precision::F32, walls());
    slabs_match_the_serial_lattice::<f64>(Precision::F64, ZBoundary::Periodic);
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
hinge_viscosity = 0.25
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
fn suspension_runs_in_slabs_and_blocks_write_bitwise_the_serial_files() {
    let run = |text: &str, ranks: usize, dir: &Path| {
        let l = config::parse(text, "test", &[]).unwrap();
        ThreadComm::run(ranks, |_| {
            capsule_run::run_capsules_from(&l, dir, Path::new("."), None, &quiet(None))
                .expect("capsule run")
        });
        steady(files(dir))
    };
    // y-slabs with both kernels; z-slabs (walls on some ranks only) and 2 x 2 blocks, whose
    // corner the contact, the ghosts and the velocity halo cross, with the wider one.
    type Case = (&'static str, Option<[usize; 3]>, &'static [usize]);
    let cases: [Case; 4] = [
        ("two_point", None, &[2, 3]),
        ("peskin4", None, &[2, 3]),
        ("peskin4", Some([1, 1, 3]), &[3]),
        ("peskin4", Some([1, 2, 2]), &[4]),
    ];
    for (kernel, blocks, ranks) in cases {
        let text = with_blocks(
            &format!("{SUSPENSION}[ibm]\nkernel = \"{kernel}\"\n"),
            blocks,
        );
        let serial = fresh(&format!("caps-serial-{kernel}-{blocks:?}"));
        let want = run(&text, 1, &serial);
        assert!(want.contains_key("capsules.csv") && want.contains_key("summary.json"));
        for &ranks in ranks {
            let dir = fresh(&format!("caps-{ranks}-{blocks:?}-{kernel}"));
            run(&text, ranks, &dir);
            // The comparison reads the files again: normalise summary.json in place.
            let s = steady(files(&dir));
            std::fs::write(dir.join("summary.json"), &s["summary.json"]).unwrap();
            assert_same_as_serial(
                &want,
                &dir,
                [24, 24, 24],
                &format!("{kernel}, {ranks} ranks, blocks {blocks:?}"),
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
    // On 4 ranks as 2 x 2 blocks it also straddles the z boundary (z = 12) and so all four
    // blocks at their common corner.
    let in_blocks = config::parse(&with_blocks(text, Some([1, 2, 2])), "test", &[]).unwrap();
    for ranks in [1, 2, 3, 4] {
        let dir = fresh(&format!("straddle-{ranks}"));
        let l = if ranks == 4 { &in_blocks } else { &l };
        ThreadComm::run(ranks, |_| {
            capsule_run::run_capsules_from(l, &dir, Path::new("."), None, &quiet(None))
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
/// last rank / rank 0 boundary), and, in z-slabs and 2 x 2 blocks, down across z = 12 too (A
/// and B then touch at the corner of four blocks). Each rank must hold exactly the capsules
/// whose centroid lies in its block, C must migrate, A and B must touch, and the gathered state
/// must be bitwise the serial one every 40 steps.
#[test]
fn capsules_are_owned_by_the_rank_of_their_centroid_migrate_and_touch_across_blocks() {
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
    type Snap = (
        Vec<[f64; 3]>,
        Vec<[f64; 3]>,
        Vec<[f64; 3]>,
        Vec<[f64; 3]>,
        Vec<f64>,
        usize,
    );
    let run = |ranks: usize, blocks: Option<[usize; 3]>| {
        // C also goes down across z = 12 when z is split: from z = 12.6 to below 12.
        let (text, cz) = match blocks {
            Some(_) => (
                text.replace("[18.5, 1.5, 12.0]", "[18.5, 1.5, 12.6]"),
                -6e-4,
            ),
            None => (text.to_string(), 0.0),
        };
        let l = config::parse(&with_blocks(&text, blocks), "test", &[]).unwrap();
        let d = capsflow::units::Derived::from_config(&l.config);
        ThreadComm::run(ranks, |rank| {
            let mut sys = capsule_run::build(&l, &d, Path::new(".")).unwrap();
            sys.node_force = vec![[0.0, 4e-4, 0.0], [0.0, -4e-4, 0.0], [0.0, -6e-4, cz]];
            let split = sys.fluid.blocks();
            let (mut held, mut snaps) = (Vec::new(), Vec::<Snap>::new());
            let mut wrong = Vec::new();
            for step in 1..=240 {
                sys.step().unwrap();
                let ids = sys.held();
                for (c, &id) in ids.iter().enumerate() {
                    let x = &sys.capsules.positions()[sys.capsules.node_range(c)];
                    let n = x.len() as f64;
                    let cy = x.iter().map(|p| p[1]).sum::<f64>() / n;
                    let cz = x.iter().map(|p| p[2]).sum::<f64>() / n;
                    let row = (cy.rem_euclid(24.0).floor() as usize).min(23);
                    let plane = cz.floor().clamp(0.0, 23.0) as usize;
                    let owner = split.as_ref().map_or(0, |b| b.owner(row, plane));
                    // Collected, not asserted here: a panicking rank would leave the others
                    // waiting in the next exchange.
                    if owner != rank {
                        wrong.push(format!(
                            "step {step}: capsule {id} (cy {cy}, cz {cz}) on rank {rank}"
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
            (held, snaps, wrong, split.map(|b| b.shape()))
        })
    };
    for blocks in [None, Some([1, 1, 2]), Some([1, 2, 2])] {
        let serial = run(1, blocks).remove(0).1;
        assert!(
            serial.iter().any(|s| s.5 > 0),
            "A and B never touched: the test does not test contact across blocks"
        );
        let ranks: &[usize] = match blocks {
            None => &[2, 3, 4],
            Some([_, by, bz]) => &[by * bz],
        };
        for &ranks in ranks {
            let out = run(ranks, blocks);
            let what = format!("{ranks} ranks, blocks {:?}", out[0].3);
            let wrong: Vec<&String> = out.iter().flat_map(|o| &o.2).collect();
            assert!(wrong.is_empty(), "{what}: {wrong:?}");
            for step in 0..240 {
                let mut all: Vec<usize> = out.iter().flat_map(|o| o.0[step].clone()).collect();
                all.sort_unstable();
                assert_eq!(
                    all,
                    vec![0, 1, 2],
                    "{what}, step {}: held once each",
                    step + 1
                );
            }
            // C starts on rank 0 (y-slabs) and ends on the last; in blocks it changes rank
            // twice, across y = 0 and across z = 12.
            let holders: std::collections::BTreeSet<usize> = (0..240)
                .flat_map(|step| {
                    out.iter()
                        .enumerate()
                        .filter(move |(_, o)| o.0[step].contains(&2))
                })
                .map(|(r, _)| r)
                .collect();
            let (first, last) = (&out[0].0[0], &out[ranks - 1].0[239]);
            if blocks.is_none() {
                assert!(
                    first.contains(&2) && last.contains(&2),
                    "{what}: capsule C did not migrate ({first:?} … {last:?})"
                );
            } else {
                let expect = if ranks > 2 { 3 } else { 2 };
                assert!(
                    holders.len() >= expect,
                    "{what}: C held by ranks {holders:?} only"
                );
            }
            for (rank, o) in out.iter().enumerate() {
                for (k, (a, b)) in serial.iter().zip(&o.1).enumerate() {
                    assert!(
                        a == b,
                        "{what}, rank {rank}: state at step {} differs from the serial run",
                        40 * (k + 1)
                    );
                }
            }
        }
    }
}
