//! The fluid-only run (no capsules): the fluid built from a configuration, stepped, with
//! `fluid.csv` and VTK snapshots; also the builder of every run's fluid.

use super::driver::{self, Outcome, RunOptions};
use super::outputs::*;
use super::{plan, stability};
use crate::config::{BoundaryZ, Device, Initial, Loaded};
use crate::fluid::ZBoundary;
use crate::io::checkpoint::Checkpoint;
use crate::parallel::is_root;
use crate::solver::{new_fluid_with, FluidSolver};
use crate::units::Derived;
use anyhow::{Context, Result};
use std::path::Path;

/// Builds the fluid of a configuration, initialised as asked (an error where its device is
/// not available).
pub fn build_fluid(l: &Loaded, d: &Derived) -> Result<Box<dyn FluidSolver>> {
    build_fluid_on(l, d, None)
}

/// [`build_fluid`] as this rank's slab of a distributed run when `comm` is given
/// ([`crate::parallel`]); an error when the lattice cannot be split between its ranks.
pub fn build_fluid_on(
    l: &Loaded,
    d: &Derived,
    comm: Option<std::sync::Arc<dyn crate::parallel::Comm>>,
) -> Result<Box<dyn FluidSolver>> {
    build_fluid_in(l, d, comm, l.config.domain.blocks)
}

/// [`build_fluid_on`] split into `blocks` ([b_x, b_y, b_z]; `None`: automatically).
pub fn build_fluid_in(
    l: &Loaded,
    d: &Derived,
    comm: Option<std::sync::Arc<dyn crate::parallel::Comm>>,
    blocks: Option<[usize; 3]>,
) -> Result<Box<dyn FluidSolver>> {
    let c = &l.config;
    let boundary = match c.domain.boundary_z {
        BoundaryZ::Walls => ZBoundary::Walls {
            bottom: [-d.wall_speed, 0.0, 0.0],
            top: [d.wall_speed, 0.0, 0.0],
        },
        BoundaryZ::Periodic => ZBoundary::Periodic,
    };
    let dom = &c.domain;
    let mut fl = match comm {
        None if dom.device == Device::Gpu => gpu_fluid(dom, boundary)?,
        None => new_fluid_with(dom.precision, dom.streaming, dom.size, dom.tau, boundary),
        Some(_) if dom.device == Device::Gpu => anyhow::bail!(
            "domain.device = \"gpu\" runs in one process; distributed (MPI) runs are CPU only"
        ),
        Some(comm) => crate::parallel::distributed_fluid(
            comm,
            dom.precision,
            dom.size,
            dom.tau,
            boundary,
            blocks,
        )
        .map_err(anyhow::Error::msg)?,
    };
    fl.set_rates(dom.rates())
        .map_err(|e| anyhow::anyhow!("domain.collision: {e}"))?;
    match c.flow.initial {
        Initial::Couette if d.shear_rate > 0.0 => fl.init_couette(d.shear_rate),
        _ => fl.init_rest(),
    }
    if c.flow.body_force != [0.0; 3] {
        fl.force_field().set_uniform(Some(c.flow.body_force));
    }
    Ok(fl)
}

/// The fluid of `[domain]` on the GPU ([`crate::gpu`]).
#[cfg(feature = "gpu")]
fn gpu_fluid(dom: &crate::config::Domain, boundary: ZBoundary) -> Result<Box<dyn FluidSolver>> {
    use crate::fluid::storage::Precision;
    match dom.precision {
        Precision::F64 => crate::gpu::new_fluid::<f64>(dom.size, dom.tau, boundary, dom.streaming),
        Precision::F32 => crate::gpu::new_fluid::<f32>(dom.size, dom.tau, boundary, dom.streaming),
    }
    .map_err(anyhow::Error::msg)
}

#[cfg(not(feature = "gpu"))]
fn gpu_fluid(_: &crate::config::Domain, _: ZBoundary) -> Result<Box<dyn FluidSolver>> {
    anyhow::bail!(
        "domain.device = \"gpu\" needs capsflow built with its GPU backend: \
         cargo build --release --features gpu (and an OpenCL driver)"
    )
}

/// A fluid-only run: `fluid.csv`, VTK snapshots with a `.pvd` series.
pub fn run_fluid(l: &Loaded, dir: &Path, quiet: bool) -> Result<()> {
    let opts = RunOptions {
        quiet,
        ..Default::default()
    };
    run_fluid_from(l, dir, None, &opts).map(|_| ())
}

/// A fluid-only run from step 0 (`ck` = None) or continued after a checkpoint.
pub fn run_fluid_from(
    l: &Loaded,
    dir: &Path,
    ck: Option<Checkpoint>,
    opts: &RunOptions,
) -> Result<Outcome> {
    let d = Derived::from_config(&l.config);
    crate::units::check_step_counts(&l.config, &d).map_err(anyhow::Error::msg)?;
    let mut fl = build_fluid_on(l, &d, crate::parallel::world())?;
    let config = config_text(l, ck.as_ref())?;
    let (out, first) = match &ck {
        None => {
            announce_plan(&plan::plan(&d, l.config.domain.tau, None), opts)?;
            if is_root() {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("creating output folder {}", dir.display()))?;
            }
            clear_previous_run(dir, opts.quiet)?;
            write_resolved(dir, l, &d)?;
            (FluidOutput::create(dir, &d, &*fl)?, 0)
        }
        Some(ck) => {
            driver::restore_fluid(&mut *fl, ck)?;
            anyhow::ensure!(
                ck.positions.is_empty()
                    && ck.maxwell.is_empty()
                    && ck.slip.is_empty()
                    && ck.last_interpolated.is_empty(),
                "checkpoint holds capsules but the configuration has none"
            );
            (FluidOutput::resume(dir, ck.mass0, ck.step)?, ck.step + 1)
        }
    };
    let mut run = FluidRun {
        fl,
        out,
        d: &d,
        limits: &l.config.stability,
        config,
    };
    driver::drive(&mut run, &d, dir, first, opts)
}

struct FluidRun<'a> {
    fl: Box<dyn FluidSolver>,
    out: FluidOutput,
    d: &'a Derived,
    limits: &'a stability::Limits,
    config: String,
}

impl driver::Stepper for FluidRun<'_> {
    fn initial(&mut self) -> Result<()> {
        Ok(())
    }
    fn step(&mut self, _step: u64) -> Result<()> {
        self.fl.step();
        Ok(())
    }
    fn output(&mut self, step: u64) -> Result<String> {
        let scan = self.out.record(&*self.fl, self.d, step)?;
        self.out
            .check(&scan, self.limits, stability::When::of(self.d, step))?;
        Ok(format!("max|u| {:.3e}", scan.max_speed))
    }
    fn snapshot(&mut self, step: u64) -> Result<()> {
        self.out.snapshot(&*self.fl, self.d, step)
    }
    fn diagnostic(&mut self, dir: &Path) -> Result<Vec<std::path::PathBuf>> {
        Ok(vec![write_fluid_vti(&*self.fl, &dir.join("fluid.vti"))?])
    }
    fn sync_outputs(&mut self) -> Result<()> {
        self.out.sync()
    }
    fn checkpoint(&mut self, step: u64) -> Checkpoint {
        fluid_checkpoint(&*self.fl, step, self.out.mass0(), &self.config, "")
    }
    fn cells(&self) -> usize {
        self.fl.cells()
    }
}
