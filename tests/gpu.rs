//! The GPU backend (feature `gpu`) against the CPU: the fluid step in both precisions, the
//! exact flows, the momentum transfer of the coupling, a capsule and a suspension end to end,
//! and checkpoints carried between the devices. CI runs these on PoCL, the CPU implementation
//! of OpenCL; on a machine with a GPU they run there (`CAPSFLOW_OPENCL_DEVICE` picks one).
#![cfg(feature = "gpu")]

use capsflow::config::{KernelKind, Precision};
use capsflow::fluid::{Fluid, Storage, Streaming, ZBoundary};
use capsflow::gpu::{GpuDevice, GpuFluid, GpuStorage};
use capsflow::ibm::{FusedSpread, Grid, SpreadBuffers};
use capsflow::io::csv::Table;
use capsflow::sim::coupled::Coupled;
use capsflow::sim::FluidSolver;
use rand::{RngExt, SeedableRng};
use std::path::Path;
use std::process::Command;
mod common;
use common::{capsule, run, tmpdir, DENSE};

fn walls(uw: f64) -> ZBoundary {
    ZBoundary::Walls {
        bottom: [-uw, 0.0, 0.0],
        top: [uw, 0.0, 0.0],
    }
}

fn gpu<S: GpuStorage>(size: [usize; 3], tau: f64, b: ZBoundary) -> GpuFluid<S> {
    GpuFluid::<S>::new(GpuDevice::open().unwrap(), size, tau, b).unwrap()
}

fn gpu_with<S: GpuStorage>(
    size: [usize; 3],
    tau: f64,
    b: ZBoundary,
    streaming: Streaming,
) -> GpuFluid<S> {
    GpuFluid::<S>::with_streaming(GpuDevice::open().unwrap(), size, tau, b, streaming).unwrap()
}

fn cpu<S: Storage>(size: [usize; 3], tau: f64, b: ZBoundary) -> Fluid<S> {
    Fluid::<S>::with_streaming(size, tau, b, Streaming::TwoLattice)
}

/// Populations from export bytes, as f64.
fn values<S: Storage>(bytes: &[u8]) -> Vec<f64> {
    bytes
        .chunks_exact(S::BYTES)
        .map(|b| S::read_le(b).load())
        .collect()
}

/// max |a − b| / max |a|.
fn rel_diff(a: &[f64], b: &[f64]) -> f64 {
    let scale = a.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    a.iter()
        .zip(b)
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
        / scale
}

/// Both fluids stepped `steps` times with the same force field: a uniform part and a random
/// force in a few rows, changed every step (as a coupled run changes it); returns the
/// relative difference of the populations, of the step velocity in the forced rows and of
/// the wall stress.
fn compare_step<S: GpuStorage>(
    size: [usize; 3],
    b: ZBoundary,
    steps: usize,
    streaming: Streaming,
    trt: bool,
) -> [f64; 4] {
    let tau = 0.8;
    let mut c = cpu::<S>(size, tau, b);
    let mut g = gpu_with::<S>(size, tau, b, streaming);
    if trt {
        // Λ = 3/16: ω⁻ = 1/1.125 ≠ ω⁺, the two-rate arithmetic on both devices.
        let r = capsflow::lattice::Rates::trt(tau, 3.0 / 16.0);
        FluidSolver::set_rates(&mut c, r).unwrap();
        FluidSolver::set_rates(&mut g, r).unwrap();
    }
    c.init_couette(2e-3 / size[2] as f64);
    g.init_couette(2e-3 / size[2] as f64);
    c.keep_step_velocity(true);
    FluidSolver::keep_step_velocity(&mut g, true);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let [nx, ny, nz] = size;
    let mut du = 0.0f64;
    let mut umax = 0.0f64;
    for step in 0..steps {
        let uniform = (step % 3 != 2).then_some([1e-7, -2e-7, 0.0]);
        c.force.set_uniform(uniform);
        g.force_field().set_uniform(uniform);
        let mut forced = Vec::new();
        // Rows off the wall planes, so that the two-point stencil at a cell stays inside.
        for _ in 0..6 {
            let (y, z) = (rng.random_range(0..ny), rng.random_range(1..nz - 2));
            for x in 0..nx {
                let f: [f64; 3] = std::array::from_fn(|_| rng.random_range(-1e-4..1e-4));
                let idx = x + nx * (y + ny * z);
                c.force.add(idx, f);
                g.force_field().add(idx, f);
                forced.push(idx);
            }
        }
        c.step();
        FluidSolver::step(&mut g);
        // The velocity the interpolation reads, at the forced cells.
        let grid = capsflow::ibm::Grid {
            size,
            periodic_z: b == ZBoundary::Periodic,
        };
        let pos: Vec<[f64; 3]> = forced
            .iter()
            .map(|&i| {
                [
                    (i % nx) as f64,
                    ((i / nx) % ny) as f64,
                    (i / (nx * ny)) as f64,
                ]
            })
            .collect();
        let mut uc = vec![[0.0; 3]; pos.len()];
        let mut ug = vec![[0.0; 3]; pos.len()];
        FluidSolver::interpolate(&c, &grid, KernelKind::TwoPoint, &pos, &mut uc);
        g.interpolate(&grid, KernelKind::TwoPoint, &pos, &mut ug);
        for (a, b) in uc.iter().zip(&ug) {
            for k in 0..3 {
                du = du.max((a[k] - b[k]).abs());
                umax = umax.max(a[k].abs());
            }
        }
    }
    let pc = values::<S>(&c.export_populations());
    let pg = values::<S>(&FluidSolver::export_populations(&g));
    let walls = match b {
        ZBoundary::Walls { .. } => {
            let (t0, b0) = c.wall_shear_stress();
            let (t1, b1) = g.wall_shear_stress();
            ((t0 - t1).abs().max((b0 - b1).abs())) / t0.abs().max(b0.abs())
        }
        ZBoundary::Periodic => 0.0,
    };
    // The observables through the host copy (in the AA pattern's swapped layout after an
    // odd number of steps).
    let (rc, uc) = c.fields();
    let (rg, ug) = g.fields();
    let flat = |u: &[[f64; 3]]| u.iter().flatten().copied().collect::<Vec<f64>>();
    let fields = rel_diff(&rc, &rg).max(rel_diff(&flat(&uc), &flat(&ug)));
    [rel_diff(&pc, &pg), du / umax, walls, fields]
}

/// The GPU step, in two lattices and in the AA pattern, against the CPU step over 41 steps of a
/// changing force, with moving walls and periodic in z, on lattices narrower and wider than the CPU's vector rows
/// (nx 13 and 19: its f32 storage computes in f64 in the former, in f32 in the latter). The
/// kernel does the CPU's arithmetic operation for operation, so populations, step velocity
/// and wall stress must be equal bit for bit (the issue asks for 1e-6), and so must the density
/// and velocity fields read through the host copy.
#[test]
fn gpu_fluid_step_matches_the_cpu_step_in_both_precisions() {
    for (size, b) in [13, 19]
        .into_iter()
        .flat_map(|nx| [walls(1e-3), ZBoundary::Periodic].map(|b| ([nx, 7, 9], b)))
    {
        for (streaming, trt) in [
            (Streaming::TwoLattice, false),
            (Streaming::Aa, false),
            (Streaming::Aa, true),
        ] {
            // 41 steps: the AA pattern ends in its swapped layout
            let d64 = compare_step::<f64>(size, b, 41, streaming, trt);
            let d32 = compare_step::<f32>(size, b, 41, streaming, trt);
            eprintln!("{size:?} {b:?} {streaming:?} TRT {trt}: f64 {d64:?}, f32 {d32:?}");
            let what = [
                "populations",
                "step velocity",
                "wall stress",
                "density and velocity",
            ];
            for (d, p) in [(d64, "f64"), (d32, "f32")] {
                for (v, w) in d.iter().zip(what) {
                    assert!(*v == 0.0, "{p} {b:?} {streaming:?}: {w} differ by {v:e}");
                }
            }
        }
    }
}

/// Largest deviation of every cell from u_x = γ̇ (z − z_mid), over the wall speed.
fn couette_error(fl: &dyn FluidSolver, shear: f64) -> f64 {
    let [nx, ny, nz] = fl.size();
    let (_, u) = fl.fields();
    let zmid = 0.5 * (nz as f64 - 1.0);
    let mut err = 0.0f64;
    for (idx, u) in u.iter().enumerate() {
        let z = idx / (nx * ny);
        let exact = shear * (z as f64 - zmid);
        err = err
            .max((u[0] - exact).abs())
            .max(u[1].abs())
            .max(u[2].abs());
    }
    err / (shear * nz as f64 / 2.0)
}

/// Steady channel flow, plane-averaged u_x against the exact parabola: max error over u_max.
fn poiseuille_error(fl: &dyn FluidSolver, g: f64, tau: f64) -> f64 {
    let [nx, ny, nz] = fl.size();
    let (_, u) = fl.fields();
    let nu = (tau - 0.5) / 3.0;
    let h = nz as f64;
    let exact: Vec<f64> = (0..nz)
        .map(|z| g / (2.0 * nu) * (z as f64 + 0.5) * (h - 0.5 - z as f64))
        .collect();
    let umax = exact.iter().cloned().fold(0.0, f64::max);
    (0..nz)
        .map(|z| {
            let m: f64 = u[z * nx * ny..(z + 1) * nx * ny]
                .iter()
                .map(|v| v[0])
                .sum::<f64>()
                / (nx * ny) as f64;
            (m - exact[z]).abs()
        })
        .fold(0.0, f64::max)
        / umax
}

/// The exact flows stay exact on the GPU: the Couette state (initialised exactly) and the
/// Poiseuille state at the relaxation time where half-way bounce-back is exact (converged
/// on the CPU, then carried to the GPU) are kept for 2000 steps. Tolerances as the CPU's
/// own tests: 1e-12 of U_w and 1e-8 of u_max in f64; 3e-5 in f32 (the paper's velocities).
#[test]
fn couette_and_poiseuille_stay_exact_on_the_gpu() {
    fn check<S: GpuStorage>(tol_c: f64, tol_p: f64) {
        let size = [4, 3, 16];
        let uw = 1e-3;
        let shear = 2.0 * uw / 16.0;
        let mut g = gpu::<S>(size, 0.8, walls(uw));
        g.init_couette(shear);
        for _ in 0..2000 {
            g.step();
        }
        let e = couette_error(&g, shear);
        eprintln!("{} Couette after 2000 GPU steps: {e:e}", S::NAME);
        assert!(e < tol_c, "{}: Couette error {e:e}", S::NAME);

        let tau = 0.5 + (3.0f64 / 16.0).sqrt();
        let nu = (tau - 0.5) / 3.0;
        let gx = 1e-3 * 8.0 * nu / 256.0;
        let mut c = cpu::<S>(size, tau, walls(0.0));
        c.force.set_uniform(Some([gx, 0.0, 0.0]));
        for _ in 0..30_000 {
            c.step();
        }
        let mut g = gpu::<S>(size, tau, walls(0.0));
        g.import_populations(&c.export_populations(), c.steps())
            .unwrap();
        g.force_field().set_uniform(Some([gx, 0.0, 0.0]));
        for _ in 0..2000 {
            g.step();
        }
        let e = poiseuille_error(&g, gx, tau);
        eprintln!("{} Poiseuille after 2000 GPU steps: {e:e}", S::NAME);
        assert!(e < tol_p, "{}: Poiseuille error {e:e}", S::NAME);
    }
    check::<f64>(1e-12, 1e-8);
    check::<f32>(3e-5, 3e-5);
}

/// Through a coupled step on the GPU the fluid gains exactly the sum of the nodal forces (a
/// net force on every node of a capsule straddling the periodic boundary), to the same
/// 1e-13 as on the CPU.
#[test]
fn coupled_step_on_the_gpu_transfers_exactly_the_nodal_forces() {
    let size = [20, 18, 16];
    let mut fluid: Box<dyn FluidSolver> = Box::new(gpu::<f64>(size, 1.0, ZBoundary::Periodic));
    fluid.init_rest();
    let caps = capsule(1e-3, 4.0, 6, [0.3, -0.4, 7.5], 1.2);
    let mut sys = Coupled::new(fluid, caps, KernelKind::TwoPoint, true);
    sys.node_force = vec![[2e-5, -1e-5, 3e-5]];
    let p0 = sys.fluid.momentum();
    sys.step().unwrap();
    let p1 = sys.fluid.momentum();
    let scale: f64 = sys
        .forces
        .iter()
        .map(|f| f[0].abs() + f[1].abs() + f[2].abs())
        .sum();
    for a in 0..3 {
        let total: f64 = sys.forces.iter().map(|f| f[a]).sum();
        assert!(total.abs() > 1e-3, "net force too small to test");
        assert!(
            (p1[a] - p0[a] - total).abs() < 1e-13 * scale,
            "momentum {} vs {total}",
            p1[a] - p0[a]
        );
    }
}

/// The immersed boundary on the device: the forced rows gathered there from the host's
/// stencil records and the velocities interpolated there from the same records are the
/// CPU's bit for bit (fused spreading and interpolation), with the three kernels, walls and a
/// periodic box, with and without a uniform force, over steps in which the nodes move. The
/// velocity field read back for an output (which needs the device's force rows) is the
/// CPU's too.
#[test]
fn spreading_and_interpolation_on_the_gpu_are_the_cpus_bit_for_bit() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(11);
    for (size, periodic_z) in [([20, 18, 16], false), ([17, 12, 10], true)] {
        for k in [
            KernelKind::TwoPoint,
            KernelKind::Peskin3,
            KernelKind::Peskin4,
        ] {
            for uniform in [None, Some([1e-6, -2e-6, 5e-7])] {
                let b = if periodic_z {
                    ZBoundary::Periodic
                } else {
                    walls(0.01)
                };
                let mut c = cpu::<f64>(size, 0.9, b);
                let mut g = gpu::<f64>(size, 0.9, b);
                for fl in [&mut c as &mut dyn FluidSolver, &mut g] {
                    fl.keep_step_velocity(true);
                    fl.force_field().set_uniform(uniform);
                }
                let grid = Grid { size, periodic_z };
                let nz = size[2] as f64;
                let mut pos: Vec<[f64; 3]> = (0..300)
                    .map(|_| {
                        [
                            rng.random_range(0.0..size[0] as f64),
                            rng.random_range(0.0..size[1] as f64),
                            rng.random_range(3.0..nz - 4.0),
                        ]
                    })
                    .collect();
                let frc: Vec<[f64; 3]> = (0..pos.len())
                    .map(|_| std::array::from_fn(|_| rng.random_range(-1e-4..1e-4)))
                    .collect();
                let (mut bc, mut bg) = (SpreadBuffers::default(), SpreadBuffers::default());
                for _ in 0..4 {
                    FusedSpread::prepare(&mut bc, &grid, k, &pos, &frc, c.force_field());
                    FluidSolver::step_filling(&mut c, &FusedSpread::view(&bc, &grid, k));
                    FusedSpread::prepare(&mut bg, &grid, k, &pos, &frc, g.force_field());
                    FluidSolver::step_filling(&mut g, &FusedSpread::view(&bg, &grid, k));
                    let mut uc = vec![[0.0; 3]; pos.len()];
                    let mut ug = vec![[1.0; 3]; pos.len()];
                    FluidSolver::interpolate(&c, &grid, k, &pos, &mut uc);
                    FluidSolver::interpolate(&g, &grid, k, &pos, &mut ug);
                    let what = format!("{k:?}, {size:?}, uniform {uniform:?}");
                    same(&uc, &ug, &format!("node velocities, {what}"));
                    assert!(uc.iter().any(|u| u[0] != 0.0), "no flow, {what}");
                    same(
                        &FluidSolver::export_populations(&c),
                        &FluidSolver::export_populations(&g),
                        &format!("populations, {what}"),
                    );
                    let (fc, fg) = (FluidSolver::fields(&c), FluidSolver::fields(&g));
                    same(&fc.0, &fg.0, &format!("density field, {what}"));
                    same(&fc.1, &fg.1, &format!("velocity field, {what}"));
                    for (p, u) in pos.iter_mut().zip(&uc) {
                        for a in 0..3 {
                            p[a] += 300.0 * u[a];
                        }
                    }
                }
                assert_eq!(g.device_spread_steps(), 4, "the device spread");
            }
        }
    }
}

/// Fails with the first entry where `a` and `b` differ (bitwise, as `==` on the values).
fn same<T: PartialEq + std::fmt::Debug>(a: &[T], b: &[T], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    if let Some(i) = (0..a.len()).find(|&i| a[i] != b[i]) {
        panic!("{what}: entry {i} differs: {:?} against {:?}", a[i], b[i]);
    }
}

fn column(dir: &Path, file: &str, name: &str) -> Vec<f64> {
    Table::read(&dir.join(file)).unwrap().column(name).unwrap()
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len(), "the runs wrote different numbers of rows");
    a.iter().zip(b).fold(0.0, |m, (x, y)| m.max((x - y).abs()))
}

fn capsflow(args: &[&str]) {
    let o = Command::new(env!("CARGO_BIN_EXE_capsflow"))
        .args(args)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "capsflow {args:?} failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// The quick capsule (`examples/quick_capsule.toml`, Ca = 0.2) for 1 t* on the GPU against
/// the CPU in f64: D(t) and θ(t) equal (the issue asks for 1e-4; the fluid steps are equal bit
/// for bit, and the immersed boundary runs on the host either way). Then a run started on the
/// GPU, stopped at its checkpoint and resumed on the CPU, and one the other way round, give
/// the CPU's run too.
#[test]
fn quick_capsule_on_the_gpu_matches_the_cpu_and_resumes_across_devices() {
    let dir = tmpdir("gpu", "quick");
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/quick_capsule.toml"),
    )
    .unwrap();
    let sets = [
        "--set",
        "run.duration=1.0",
        "--set",
        "run.vtk_every=0",
        "--set",
        "run.checkpoint_every=0.5",
        "--set",
        "run.output_every=0.05",
    ];
    let c = run(&dir, "cpu", &text, &sets);
    let g = run(
        &dir,
        "gpu",
        &text,
        &[&sets[..], &["--device", "gpu"]].concat(),
    );
    for col in ["D", "theta"] {
        let d = max_abs_diff(
            &column(&c, "capsules.csv", col),
            &column(&g, "capsules.csv", col),
        );
        eprintln!("GPU against CPU, {col}: max |difference| {d:e}");
        assert!(d == 0.0, "{col} differs by {d:e}");
    }
    // GPU to the half-way checkpoint, then the CPU; and the other way round.
    for (first, then, name) in [("gpu", "cpu", "g2c"), ("cpu", "gpu", "c2g")] {
        let half = run(
            &dir,
            name,
            &text,
            &[&sets[..], &["--device", first, "--stop-at-step", "300"]].concat(),
        );
        capsflow(&[
            "resume",
            half.to_str().unwrap(),
            "--quiet",
            "--device",
            then,
        ]);
        for col in ["D", "theta"] {
            let d = max_abs_diff(
                &column(&c, "capsules.csv", col),
                &column(&half, "capsules.csv", col),
            );
            eprintln!("{first} then {then}, {col}: max |difference| from the CPU run {d:e}");
            assert!(d == 0.0, "{first} then {then}: {col} differs by {d:e}");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A small dense suspension with contact (φ = 0.25, 36³, capsules of R = 4) runs its 0.5 t*
/// on the GPU with no overlap, and with the CPU's particle stress, viscosities, deformation
/// and gaps, bit for bit.
#[test]
fn dense_suspension_with_contact_runs_on_the_gpu() {
    let dir = tmpdir("gpu", "dense");
    let sets = ["--set", "run.duration=0.5", "--set", "run.vtk_every=0"];
    let c = run(&dir, "cpu", DENSE, &sets);
    let g = run(
        &dir,
        "gpu",
        DENSE,
        &[&sets[..], &["--device", "gpu"]].concat(),
    );
    for col in ["mu_r_stresslet", "mu_r_wall", "mean_D", "min_gap"] {
        let a = column(&c, "suspension.csv", col);
        let b = column(&g, "suspension.csv", col);
        let scale = a.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let d = max_abs_diff(&a, &b) / scale;
        eprintln!("suspension {col}: relative difference {d:e}");
        assert!(d == 0.0, "{col} differs by {d:e}");
    }
    let gap = column(&g, "suspension.csv", "min_gap");
    assert!(gap.iter().all(|&x| x > 0.0), "capsules overlapped: {gap:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `[domain] device = "gpu"` with f32 storage builds and reports its precision; a bad device
/// name is refused with the field and the allowed values.
#[test]
fn device_field_selects_the_backend_and_names_the_allowed_values() {
    let base = "[domain]\nsize = [8, 8, 8]\n[run]\nsteps = 4\noutput_every = 2\n";
    let l = capsflow::config::parse(
        base,
        "t.toml",
        &[
            "domain.device=\"gpu\"".into(),
            "domain.precision=\"f32\"".into(),
        ],
    )
    .unwrap();
    let d = capsflow::units::Derived::from_config(&l.config);
    let fl = capsflow::sim::build_fluid(&l, &d).unwrap();
    assert_eq!(fl.precision(), "f32");
    assert_eq!(l.config.domain.precision, Precision::F32);
    let e = capsflow::config::parse(base, "t.toml", &["domain.device=\"tpu\"".into()])
        .unwrap_err()
        .0;
    assert!(
        e.contains("domain.device") && e.contains("gpu"),
        "unhelpful error: {e}"
    );
}
