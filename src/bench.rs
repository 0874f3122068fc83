//! Benchmarks of the fluid step against a memory-bandwidth roofline measured in the same
//! process (docs/design.md §8).
//!
//! The probe streams `a[i] = s·b[i]` over arrays far larger than the caches with ordinary
//! stores, and counts the DRAM traffic it really causes: the read of b, the write-allocate read
//! of a and the write-back of a (3 words per element). The LB step is charged the same way for
//! what it really moves per cell: the two-lattice step writes the new lattice with streaming
//! stores where the CPU has them (x86-64 with AVX, both precisions), so 2·19 words (read +
//! write, no write-allocate), else 3·19 words; the AA step ([`crate::fluid::aa`]) reads and
//! writes back the same lines in place, 2·19 words. roofline MLUPS = bandwidth / bytes per
//! cell. `roofline_write_allocate_mlups` is the bound of a two-lattice kernel with plain
//! stores (3·19 words: 456 B f64, 228 B f32), the figure the issue quotes;
//! `roofline_in_place_mlups` the bound of 2·19 words (304 B / 152 B).

use crate::fluid::{Fluid, Storage, Streaming, ZBoundary};
use rayon::prelude::*;
use serde::Serialize;
use std::time::Instant;

/// Sustained bandwidth of a parallel scale kernel in GB/s (best of `reps`).
pub fn bandwidth_probe(reps: usize) -> f64 {
    let n = 1usize << 25; // 256 MiB per array
    let b = vec![1.0f64; n];
    let mut a = vec![0.0f64; n];
    let chunk = 1 << 16;
    let mut best = f64::INFINITY;
    for r in 0..reps + 1 {
        let s = 1.0 + r as f64 * 1e-9;
        let t = Instant::now();
        a.par_chunks_mut(chunk)
            .zip(b.par_chunks(chunk))
            .for_each(|(a, b)| {
                for (x, y) in a.iter_mut().zip(b) {
                    *x = s * *y;
                }
            });
        let dt = t.elapsed().as_secs_f64();
        if r > 0 {
            best = best.min(dt);
        }
    }
    std::hint::black_box(&a);
    3.0 * 8.0 * n as f64 / best / 1e9
}

/// Result of `capsflow bench` for the fluid step.
#[derive(Debug, Clone, Serialize)]
pub struct FluidBench {
    pub size: [usize; 3],
    pub precision: String,
    /// `"two-lattice"` or `"aa"`.
    pub streaming: String,
    pub threads: usize,
    pub steps: usize,
    pub ms_per_step: f64,
    pub mlups: f64,
    pub bandwidth_gbs: f64,
    /// Bytes this step moves per cell (the roofline's divisor).
    pub bytes_per_cell: usize,
    pub roofline_mlups: f64,
    pub roofline_write_allocate_mlups: f64,
    pub roofline_in_place_mlups: f64,
    /// mlups / roofline_mlups.
    pub roofline_ratio: f64,
    /// AA only: mean time of its neighbour steps and of its local steps
    /// ([`crate::fluid::aa`]), in ms.
    pub ms_aa_steps: Option<[f64; 2]>,
    /// The same lattice and steps without any force (the force-free collision on every row),
    /// timed right after, and the forced step over it: what the force costs.
    pub force_free_ms_per_step: f64,
    pub forced_over_force_free: f64,
    /// The forced step again, keeping the step velocity for the interpolation as a coupled
    /// run does ([`Fluid::keep_step_velocity`]): 24 more bytes written per cell.
    pub forced_keeping_velocity_ms_per_step: f64,
    /// The forced step with the two-rate TRT arithmetic (Λ = 3/16 at this τ = 1, so
    /// ω⁻ ≠ ω⁺; at Λ = ¼ and τ = 1 TRT runs BGK's arithmetic), and over the BGK step.
    pub trt_ms_per_step: f64,
    pub trt_over_bgk: f64,
}

/// Times `steps` complete fluid steps (force field present everywhere, moving walls) at `size`,
/// after 4 untimed ones (an even number: the AA pattern starts the timing in its canonical
/// layout, and an even `steps` times as many steps of each of its two kinds); then the same
/// without force, for the cost of the force (issue 23: forced within 1.15× of force-free).
pub fn bench_fluid<S: Storage>(
    size: [usize; 3],
    steps: usize,
    bandwidth_gbs: f64,
    streaming: Streaming,
) -> FluidBench {
    let uw = 1e-3;
    let mut fl = Fluid::<S>::with_streaming(
        size,
        1.0,
        ZBoundary::Walls {
            bottom: [-uw, 0.0, 0.0],
            top: [uw, 0.0, 0.0],
        },
        streaming,
    );
    fl.init_couette(2.0 * uw / size[2] as f64);
    // A force on every row, so the forced collision variant is what is timed.
    fl.force.set_uniform(Some([1e-9, 0.0, 0.0]));
    for _ in 0..4 {
        fl.step();
    }
    // Each step timed on its own too, by parity (the AA step kinds alternate).
    let mut by_parity = [(0.0, 0usize); 2];
    let t = Instant::now();
    for k in 0..steps {
        let t1 = Instant::now();
        fl.step();
        let p = &mut by_parity[k % 2];
        p.0 += t1.elapsed().as_secs_f64();
        p.1 += 1;
    }
    let dt = t.elapsed().as_secs_f64();
    // ms per step of `steps` steps after 4 untimed ones, in the fluid's state as set.
    let ms_per_step = |fl: &mut Fluid<S>| {
        for _ in 0..4 {
            fl.step();
        }
        let t = Instant::now();
        for _ in 0..steps {
            fl.step();
        }
        t.elapsed().as_secs_f64() / steps as f64 * 1e3
    };
    fl.force.set_uniform(None);
    let force_free = ms_per_step(&mut fl);
    fl.force.set_uniform(Some([1e-9, 0.0, 0.0]));
    fl.keep_step_velocity(true);
    let keeping = ms_per_step(&mut fl);
    fl.keep_step_velocity(false);
    fl.set_rates(crate::lattice::Rates::trt(1.0, 3.0 / 16.0))
        .expect("TRT rates of this fluid's τ");
    let trt = ms_per_step(&mut fl);
    let cells = (size[0] * size[1] * size[2]) as f64;
    let mlups = cells * steps as f64 / dt / 1e6;
    let ms_aa_steps = (streaming == Streaming::Aa && steps >= 2)
        .then(|| by_parity.map(|(t, n)| t / n as f64 * 1e3));
    let word = std::mem::size_of::<S>();
    let streams = match streaming {
        Streaming::TwoLattice if !S::STREAMING_STORES => 3,
        _ => 2,
    };
    let q = crate::lattice::Q;
    let bytes_per_cell = streams * q * word;
    let bound = |bytes: usize| bandwidth_gbs * 1e9 / bytes as f64 / 1e6;
    let roofline = bound(bytes_per_cell);
    FluidBench {
        size,
        precision: S::NAME.to_string(),
        streaming: streaming.name().to_string(),
        threads: rayon::current_num_threads(),
        steps,
        ms_per_step: dt / steps as f64 * 1e3,
        mlups,
        bandwidth_gbs,
        bytes_per_cell,
        roofline_mlups: roofline,
        roofline_write_allocate_mlups: bound(3 * q * word),
        roofline_in_place_mlups: bound(2 * q * word),
        roofline_ratio: mlups / roofline,
        ms_aa_steps,
        force_free_ms_per_step: force_free,
        forced_over_force_free: dt / steps as f64 * 1e3 / force_free,
        forced_keeping_velocity_ms_per_step: keeping,
        trt_ms_per_step: trt,
        trt_over_bgk: trt / (dt / steps as f64 * 1e3),
    }
}

/// Result of `capsflow bench --device gpu`: the fluid step on an OpenCL device against the
/// device's own copy-kernel bandwidth, measured in the same process.
#[cfg(feature = "gpu")]
#[derive(Debug, Clone, Serialize)]
pub struct GpuFluidBench {
    pub device: String,
    pub size: [usize; 3],
    pub precision: String,
    /// `"two-lattice"` or `"aa"`.
    pub streaming: String,
    pub steps: usize,
    pub ms_per_step: f64,
    pub mlups: f64,
    /// The copy kernel's bandwidth (read + write counted), GB/s.
    pub bandwidth_gbs: f64,
    /// Each population read once and written once (two lattices and AA alike).
    pub bytes_per_cell: usize,
    pub roofline_mlups: f64,
    pub roofline_ratio: f64,
    /// The same steps without any force, and the forced step over it.
    pub force_free_ms_per_step: f64,
    pub forced_over_force_free: f64,
}

/// Times `steps` fluid steps on the GPU (force on every row, moving walls) after 4 untimed
/// ones, then force-free, against a copy kernel over 512 MB (or a quarter of what the
/// lattice allocates, whichever is less) in the same process.
#[cfg(feature = "gpu")]
pub fn bench_fluid_gpu<S: crate::gpu::GpuStorage>(
    size: [usize; 3],
    steps: usize,
    streaming: Streaming,
) -> Result<GpuFluidBench, String> {
    use crate::solver::FluidSolver;
    let uw = 1e-3;
    let dev = crate::gpu::GpuDevice::open()?;
    let mut fl = crate::gpu::GpuFluid::<S>::with_streaming(
        dev.clone(),
        size,
        1.0,
        ZBoundary::Walls {
            bottom: [-uw, 0.0, 0.0],
            top: [uw, 0.0, 0.0],
        },
        streaming,
    )?;
    fl.init_couette(2.0 * uw / size[2] as f64);
    let cells = size[0] * size[1] * size[2];
    let lattice_mb = (2 * crate::lattice::Q * cells * S::BYTES) >> 20;
    let bandwidth_gbs = dev.copy_bandwidth((lattice_mb / 4).clamp(16, 512), 5)?;
    let time = |fl: &mut crate::gpu::GpuFluid<S>| -> Result<f64, String> {
        for _ in 0..4 {
            fl.step();
        }
        fl.finish()?;
        let t = Instant::now();
        for _ in 0..steps {
            fl.step();
        }
        fl.finish()?;
        Ok(t.elapsed().as_secs_f64() / steps.max(1) as f64)
    };
    fl.force_field().set_uniform(Some([1e-9, 0.0, 0.0]));
    let forced = time(&mut fl)?;
    fl.force_field().set_uniform(None);
    let free = time(&mut fl)?;
    let bytes_per_cell = 2 * crate::lattice::Q * S::BYTES;
    let mlups = cells as f64 / forced / 1e6;
    let roofline = bandwidth_gbs * 1e9 / bytes_per_cell as f64 / 1e6;
    Ok(GpuFluidBench {
        device: fl.device_name().to_string(),
        size,
        precision: S::NAME.to_string(),
        streaming: streaming.name().to_string(),
        steps,
        ms_per_step: forced * 1e3,
        mlups,
        bandwidth_gbs,
        bytes_per_cell,
        roofline_mlups: roofline,
        roofline_ratio: mlups / roofline,
        force_free_ms_per_step: free * 1e3,
        forced_over_force_free: forced / free,
    })
}

#[cfg(feature = "gpu")]
impl std::fmt::Display for GpuFluidBench {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        let [nx, ny, nz] = self.size;
        writeln!(
            f,
            "GPU fluid step on {}: {nx}x{ny}x{nz}, {}, {}, {} steps",
            self.device, self.precision, self.streaming, self.steps
        )?;
        writeln!(
            f,
            "  forced step      {:.3} ms  ({:.1} MLUPS)",
            self.ms_per_step, self.mlups
        )?;
        writeln!(
            f,
            "  force-free step  {:.3} ms  (forced / force-free {:.3})",
            self.force_free_ms_per_step, self.forced_over_force_free
        )?;
        writeln!(
            f,
            "  copy kernel      {:.1} GB/s -> roofline {:.1} MLUPS at {} B/cell",
            self.bandwidth_gbs, self.roofline_mlups, self.bytes_per_cell
        )?;
        write!(f, "  MLUPS / roofline {:.3}", self.roofline_ratio)
    }
}

/// Result of `capsflow bench --config`: the coupled step of a configuration against the bare
/// fluid step of the same lattice, in one process.
#[derive(Debug, Clone, Serialize)]
pub struct CoupledBench {
    pub config: String,
    pub size: [usize; 3],
    pub capsules: usize,
    pub nodes: usize,
    pub faces: usize,
    /// MPI ranks (1: serial) and rayon threads of each.
    pub ranks: usize,
    pub threads: usize,
    pub steps: usize,
    pub coupled_ms_per_step: f64,
    pub fluid_ms_per_step: f64,
    pub coupled_mlups: f64,
    pub fluid_mlups: f64,
    /// Coupled step time / bare fluid step time.
    pub ratio: f64,
    /// Milliseconds per step of each phase of the coupled step.
    pub membrane_forces_ms: f64,
    pub contact_ms: f64,
    pub spread_ms: f64,
    pub fluid_in_coupled_ms: f64,
    pub interpolate_ms: f64,
    /// The node move; with a viscous membrane the semi-implicit solve, whose conjugate-gradient
    /// iterations per capsule and step (mean over the timed steps, and the most of any capsule
    /// since the start) are `move_iterations_mean` and `move_iterations_max`.
    pub move_ms: f64,
    pub move_iterations_mean: f64,
    pub move_iterations_max: usize,
    /// The share of the timed capsule solves that the bounds stopped at the warm start,
    /// before the preconditioner was formed.
    pub move_early_stop_share: f64,
    /// Builds of the contact's neighbour list ([`crate::contact::ContactList`]) during the
    /// timed steps (serial runs; the contact phase above averages them with the steps that
    /// reuse it, so time enough steps for a few builds).
    pub contact_list_builds: u64,
    /// The nodes with a partner within δ0 + skin and the pairs listed (from both ends), at
    /// the list's last build.
    pub contact_list_nodes: usize,
    pub contact_list_pairs: usize,
    /// On several ranks: the exchanges of ghost nodes, velocities and migrating capsules
    /// (rank 0's time), rank 0's owned nodes at the end and the ghost nodes it received per
    /// step.
    pub exchange_ms: f64,
    pub owned_nodes: usize,
    pub ghost_nodes: Option<f64>,
    /// Capsules rank 0 sent or received by migration over the warm-up and timed steps.
    pub migrated: Option<u64>,
    /// Each rank's membrane, contact, spread, fluid, interpolate, move and exchange ms/step and
    /// ghost nodes received per step.
    pub per_rank: Vec<Vec<f64>>,
    /// The steps of the configuration's whole run (`run.duration` or `run.steps`), and the
    /// wall time it would take at the measured coupled step, in hours (what a device's
    /// budget is checked against: the Ca = 1 capsule of 20 t* at 128³, say).
    pub run_steps: u64,
    pub run_hours: f64,
}

/// Times `steps` coupled steps of the configuration, then `steps` bare fluid steps (no force
/// field) of the same lattice.
pub fn bench_coupled(
    l: &crate::config::Loaded,
    name: &str,
    base: &std::path::Path,
    steps: usize,
) -> anyhow::Result<CoupledBench> {
    let d = crate::units::Derived::from_config(&l.config);
    let mut sys = crate::sim::capsule_run::build(l, &d, base)?;
    for _ in 0..3 {
        sys.step()?;
    }
    sys.times = Default::default();
    let moves0 = sys.move_stats;
    let builds0 = sys.contact_list.builds;
    sys.fluid.finish();
    let t = Instant::now();
    for _ in 0..steps {
        sys.step()?;
    }
    sys.fluid.finish();
    let coupled = t.elapsed().as_secs_f64() / steps as f64;
    let times = sys.times;
    // Every rank's phases (ms/step), for the load balance of a distributed run.
    let per = |x: f64| x / steps as f64 * 1e3;
    let mine = [
        per(times.membrane_forces),
        per(times.contact),
        per(times.spread),
        per(times.fluid),
        per(times.interpolate),
        per(times.move_nodes),
        per(times.exchange),
        sys.ghost_nodes_per_step().unwrap_or(0.0),
    ];
    let per_rank = match crate::parallel::world() {
        Some(c) => c.all_gather(&mine),
        None => vec![mine.to_vec()],
    };
    let moves = sys.move_stats;
    let contact_list_builds = sys.contact_list.builds - builds0;
    let solves = moves.solves - moves0.solves;
    let per_solve = |v: u64| {
        if solves > 0 {
            v as f64 / solves as f64
        } else {
            0.0
        }
    };
    let move_iterations_mean = per_solve(moves.iterations - moves0.iterations);
    let move_early_stop_share = per_solve(moves.early_stops - moves0.early_stops);
    let move_iterations_max = moves.max_iterations;
    let ghosts = sys.ghost_nodes_per_step();
    let migrated = sys.migrated();
    let owned_nodes = sys.capsules.num_nodes();
    sys.replicate();
    // On several ranks (mpirun) both are distributed: rank 0's times are reported.
    // The same blocks as the coupled step.
    let blocks = sys.fluid.blocks().map(|b| b.shape());
    let mut fluid = crate::sim::build_fluid_in(l, &d, crate::parallel::world(), blocks)?;
    for _ in 0..3 {
        fluid.step();
    }
    fluid.finish();
    let t = Instant::now();
    for _ in 0..steps {
        fluid.step();
    }
    fluid.finish();
    let bare = t.elapsed().as_secs_f64() / steps as f64;
    let cells = fluid.cells() as f64;
    Ok(CoupledBench {
        config: name.to_string(),
        size: fluid.size(),
        capsules: sys.capsules.len(),
        nodes: sys.capsules.num_nodes(),
        faces: sys.capsules.num_faces(),
        ranks: crate::parallel::world().map_or(1, |c| c.size()),
        threads: rayon::current_num_threads(),
        steps,
        coupled_ms_per_step: coupled * 1e3,
        fluid_ms_per_step: bare * 1e3,
        coupled_mlups: cells / coupled / 1e6,
        fluid_mlups: cells / bare / 1e6,
        ratio: coupled / bare,
        membrane_forces_ms: per(times.membrane_forces),
        contact_ms: per(times.contact),
        spread_ms: per(times.spread),
        fluid_in_coupled_ms: per(times.fluid),
        interpolate_ms: per(times.interpolate),
        move_ms: per(times.move_nodes),
        move_iterations_mean,
        move_iterations_max,
        move_early_stop_share,
        contact_list_builds,
        contact_list_nodes: sys.contact_list.listed().0,
        contact_list_pairs: sys.contact_list.listed().1,
        exchange_ms: per(times.exchange),
        owned_nodes,
        ghost_nodes: ghosts,
        migrated,
        per_rank,
        run_steps: d.steps,
        run_hours: d.steps as f64 * coupled / 3600.0,
    })
}

/// Result of `capsflow bench` on several ranks (`mpirun -np K capsflow bench ...`): the
/// distributed fluid step ([`crate::parallel::DistributedFluid`]), as rank 0 measured it.
#[derive(Debug, Clone, Serialize)]
pub struct DistributedFluidBench {
    pub size: [usize; 3],
    pub precision: String,
    pub ranks: usize,
    /// Rayon threads of each rank.
    pub threads_per_rank: usize,
    pub steps: usize,
    pub ms_per_step: f64,
    /// Whole-lattice cell updates per second over all ranks.
    pub mlups: f64,
    /// Rank 0's halo exchange per step (packing, transfer, unpacking), in ms, and its share of
    /// the step.
    pub halo_ms_per_step: f64,
    pub halo_fraction: f64,
    /// Bytes rank 0 sends per step (5 populations of each halo row and plane, in f64).
    pub halo_bytes_per_step: u64,
    /// The blocks [b_x, b_y, b_z] and the rows (y) and planes (z) of rank 0's block.
    pub blocks: [usize; 3],
    pub rows_per_rank: usize,
    pub planes_per_rank: usize,
}

/// Times `steps` distributed fluid steps on the ranks of `comm` (the set-up of
/// [`bench_fluid`]: moving walls, a force on every row), after 4 untimed ones.
pub fn bench_fluid_distributed<S: Storage>(
    comm: std::sync::Arc<dyn crate::parallel::Comm>,
    size: [usize; 3],
    steps: usize,
    blocks: Option<[usize; 3]>,
) -> Result<DistributedFluidBench, String> {
    use crate::sim::FluidSolver;
    let uw = 1e-3;
    let ranks = comm.size();
    let boundary = ZBoundary::Walls {
        bottom: [-uw, 0.0, 0.0],
        top: [uw, 0.0, 0.0],
    };
    let mut fl =
        crate::parallel::DistributedFluid::<S>::new(comm.clone(), size, 1.0, boundary, blocks)?;
    fl.init_couette(2.0 * uw / size[2] as f64);
    fl.force_field().set_uniform(Some([1e-9, 0.0, 0.0]));
    for _ in 0..4 {
        fl.step();
    }
    comm.max_i64(0);
    let (h0, b0) = fl.halo_cost();
    let t = Instant::now();
    for _ in 0..steps {
        fl.step();
    }
    comm.max_i64(0);
    let dt = t.elapsed().as_secs_f64();
    let (h1, b1) = fl.halo_cost();
    let cells = (size[0] * size[1] * size[2]) as f64;
    let ms = dt / steps as f64 * 1e3;
    let halo_ms = (h1 - h0) / steps as f64 * 1e3;
    Ok(DistributedFluidBench {
        size,
        precision: S::NAME.into(),
        ranks,
        threads_per_rank: rayon::current_num_threads(),
        steps,
        ms_per_step: ms,
        mlups: cells * steps as f64 / dt / 1e6,
        halo_ms_per_step: halo_ms,
        halo_fraction: halo_ms / ms,
        halo_bytes_per_step: (b1 - b0) / steps as u64,
        blocks: fl.blocks().shape(),
        rows_per_rank: fl.block()[0].len(),
        planes_per_rank: fl.block()[1].len(),
    })
}
/// The text report of `capsflow bench --config`.
impl std::fmt::Display for CoupledBench {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let r = self;
        write!(
            f,
            "{}: {}x{}x{}, {} capsules ({} nodes), {} ranks x {} threads\n\
             coupled {:.2} ms/step ({:.1} MLUPS), bare fluid {:.2} ms/step ({:.1} MLUPS): ratio {:.2}\n\
             per step: membrane forces {:.2} ms, contact {:.2} ms, spread {:.2} ms, fluid {:.2} ms, \
             interpolate {:.2} ms, move {:.2} ms\n\
             the configuration's run: {} steps, about {} at this step",
            r.config, r.size[0], r.size[1], r.size[2], r.capsules, r.nodes, r.ranks, r.threads,
            r.coupled_ms_per_step, r.coupled_mlups, r.fluid_ms_per_step, r.fluid_mlups, r.ratio,
            r.membrane_forces_ms, r.contact_ms, r.spread_ms, r.fluid_in_coupled_ms, r.interpolate_ms,
            r.move_ms, r.run_steps,
            if r.run_hours >= 1.0 {
                format!("{:.1} h", r.run_hours)
            } else {
                format!("{:.1} min", r.run_hours * 60.0)
            },
        )?;
        if r.ranks == 1 && r.capsules > 1 {
            write!(
                f,
                "\ncontact: the neighbour list was built {} times in the {} timed steps \
                 ({} nodes, {} pair ends listed)",
                r.contact_list_builds, r.steps, r.contact_list_nodes, r.contact_list_pairs
            )?;
        }
        if r.move_iterations_max > 0 || r.move_early_stop_share > 0.0 {
            write!(
                f,
                "\nsemi-implicit move: {:.1} conjugate-gradient iterations per capsule and step \
                 (most {}), {:.0} % of the solves stopped at the warm start by the bounds",
                r.move_iterations_mean,
                r.move_iterations_max,
                100.0 * r.move_early_stop_share
            )?;
        }
        if let Some(g) = r.ghost_nodes {
            write!(
                f,
                ", exchanges {:.2} ms\nrank 0: {} owned nodes, {:.0} ghost nodes received per step, \
                 {} capsules migrated in {} steps",
                r.exchange_ms,
                r.owned_nodes,
                g,
                r.migrated.unwrap_or(0),
                r.steps + 3
            )?;
        }
        if r.ranks > 1 {
            for (k, v) in r.per_rank.iter().enumerate() {
                write!(
                    f,
                    "\nrank {k}: membrane {:.2}, contact {:.2}, spread {:.2}, fluid {:.2}, \
                     interpolate {:.2}, move {:.2}, exchanges {:.2} ms; {:.0} ghost nodes",
                    v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7]
                )?;
            }
        }
        Ok(())
    }
}

/// The text report of `capsflow bench` on several ranks.
impl std::fmt::Display for DistributedFluidBench {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let r = self;
        write!(
            f,
            "distributed fluid step {}x{}x{} {} on {} ranks x {} threads (blocks {:?} of {} rows x \
             {} planes): {:.2} ms/step, {:.1} MLUPS; halo exchange {:.3} ms/step ({:.1} % of the \
             step), {} B sent per rank and step",
            r.size[0], r.size[1], r.size[2], r.precision, r.ranks, r.threads_per_rank,
            r.blocks, r.rows_per_rank, r.planes_per_rank, r.ms_per_step, r.mlups, r.halo_ms_per_step,
            100.0 * r.halo_fraction, r.halo_bytes_per_step
        )
    }
}

/// The text report of `capsflow bench` (the fluid step against the roofline).
impl std::fmt::Display for FluidBench {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let r = self;
        write!(
            f,
            "fluid step {}x{}x{} {} {} on {} threads: {:.2} ms/step, {:.1} MLUPS\n\
             bandwidth probe {:.1} GB/s -> roofline {:.1} MLUPS at {} B/cell: {:.0} % of roofline \
             (bound at 3·19 words with write-allocate: {:.1} MLUPS, in place at 2·19: {:.1})",
            r.size[0],
            r.size[1],
            r.size[2],
            r.precision,
            r.streaming,
            r.threads,
            r.ms_per_step,
            r.mlups,
            r.bandwidth_gbs,
            r.roofline_mlups,
            r.bytes_per_cell,
            100.0 * r.roofline_ratio,
            r.roofline_write_allocate_mlups,
            r.roofline_in_place_mlups
        )?;
        if let Some([n, l]) = r.ms_aa_steps {
            write!(f, "\nAA steps: neighbour {n:.2} ms, local {l:.2} ms")?;
        }
        write!(
            f,
            "\nwithout force: {:.2} ms/step; forced / force-free {:.2}; forced, keeping the step \
             velocity (as a coupled run): {:.2} ms/step",
            r.force_free_ms_per_step,
            r.forced_over_force_free,
            r.forced_keeping_velocity_ms_per_step
        )?;
        write!(
            f,
            "\nforced, two relaxation times (TRT): {:.2} ms/step, {:.2}× the BGK step",
            r.trt_ms_per_step, r.trt_over_bgk
        )?;
        Ok(())
    }
}
