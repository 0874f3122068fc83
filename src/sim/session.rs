//! A run with capsules that its caller advances a few steps at a time: the stepping API of
//! the Python package (`sim = capsflow.Simulation(config)`, `sim.step(n)`), in the manner of
//! ESPResSo's `system.integrator.run(n)`.
//!
//! A [`Session`] owns the same stepper as `capsflow run` ([`super::capsule_run`]) and steps it
//! through the same loop ([`driver::Loop`]), so its outputs (CSV rows, snapshots, checkpoints,
//! at the end `summary.json` and the fit) and its state after any step are bitwise those of
//! `capsflow run` with the same configuration, however the steps are split between calls.

use crate::config::Loaded;
use crate::io::checkpoint::Checkpoint;
use crate::sim::capsule_run::{finish_capsules, start_capsules, CapsuleRun};
use crate::sim::coupled::Coupled;
use crate::sim::driver::{self, Loop, Outcome, RunOptions};
use crate::units::Derived;
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

/// A run with capsules between steps, writing its outputs into its folder as it goes.
pub struct Session {
    loaded: Loaded,
    dir: PathBuf,
    opts: RunOptions,
    run: CapsuleRun,
    lp: Option<Loop>,
    started: std::time::Instant,
    stopped: Option<Outcome>,
}

impl Session {
    /// Starts a fresh run of `l` into `dir` (mesh paths relative to `base`), as `capsflow run`
    /// does, and runs its step 0 (the initial forces and the first output rows).
    pub fn start(l: Loaded, dir: &Path, base: &Path, opts: RunOptions) -> Result<Self> {
        anyhow::ensure!(
            l.config.capsule.is_some(),
            "the stepping API needs a configuration with [capsule]"
        );
        let (run, first) = start_capsules(&l, dir, base, None, &opts)?;
        Self::begin(l, dir, opts, run, first)
    }

    /// Continues the run in `dir` from the checkpoint `checkpoint` (a file), or without one
    /// from the run's newest valid checkpoint, as `capsflow resume` does; the outputs in
    /// `dir` are cut back to the checkpoint's step and continued. With `length`, the run goes
    /// on to that end instead of its own, as `capsflow resume --steps/--duration` does.
    pub fn resume(
        dir: &Path,
        checkpoint: Option<&Path>,
        opts: RunOptions,
        length: Option<driver::RunLength>,
    ) -> Result<Self> {
        let (path, mut ck) = match checkpoint {
            Some(p) => (
                p.to_path_buf(),
                Checkpoint::read(p).with_context(|| format!("reading {}", p.display()))?,
            ),
            None => driver::find_checkpoint(dir)?,
        };
        let loaded = driver::checkpoint_config(dir, &path, &mut ck, length, &opts)?;
        anyhow::ensure!(
            loaded.config.capsule.is_some(),
            "{} holds a run without capsules; the stepping API needs [capsule]",
            path.display()
        );
        let steps = Derived::from_config(&loaded.config).steps;
        anyhow::ensure!(
            ck.step < steps,
            "{}: the run is already complete ({steps} steps)",
            path.display()
        );
        let base = PathBuf::from(&ck.base);
        let (run, first) = start_capsules(&loaded, dir, &base, Some(ck), &opts)
            .with_context(|| format!("resuming from {}", path.display()))?;
        Self::begin(loaded, dir, opts, run, first)
    }

    fn begin(
        loaded: Loaded,
        dir: &Path,
        opts: RunOptions,
        run: CapsuleRun,
        first: u64,
    ) -> Result<Self> {
        let lp = Loop::start(&run, &run.d, dir, first, &opts)?;
        let mut s = Self {
            loaded,
            dir: dir.to_path_buf(),
            opts,
            run,
            lp: Some(lp),
            started: std::time::Instant::now(),
            stopped: None,
        };
        if first == 0 {
            s.advance(0)?;
        }
        Ok(s)
    }

    /// The derived lattice values of the run (steps, t* in steps, …).
    pub fn derived(&self) -> &Derived {
        &self.run.d
    }

    /// The configuration as run.
    pub fn loaded(&self) -> &Loaded {
        &self.loaded
    }

    /// The run's output folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The last step done (the state is that after it).
    pub fn step(&self) -> u64 {
        match &self.lp {
            Some(lp) => lp.next_step().saturating_sub(1),
            None => self.run.d.steps,
        }
    }

    /// The time of [`Session::step`] in t/t* (the `time` column of the outputs).
    pub fn time(&self) -> f64 {
        self.run.d.time_of(self.step())
    }

    /// Steps of the whole run (`run.steps`, or `run.duration` in steps).
    pub fn total_steps(&self) -> u64 {
        self.run.d.steps
    }

    /// Whether every step is done (and `summary.json` and the fit are written).
    pub fn is_finished(&self) -> bool {
        self.lp.is_none()
    }

    /// How the run stopped early, if it did (then it cannot be advanced further: resume it).
    pub fn stopped(&self) -> Option<&Outcome> {
        self.stopped.as_ref()
    }

    /// The stepper's message of the latest output step (⟨D⟩, μ_r).
    pub fn message(&self) -> &str {
        self.lp.as_ref().map_or("", |lp| lp.message())
    }

    /// The coupled system (fluid and capsules) after [`Session::step`].
    pub fn system(&self) -> &Coupled {
        &self.run.sys
    }

    /// Runs the next `n` steps (fewer only when a signal or `--stop-at-step` stops the run,
    /// then with a checkpoint: the outcome is returned); after the last step of the run it
    /// writes `summary.json` and the fit, as `capsflow run` does at its end. Asking for more
    /// steps than are left is an error that changes nothing.
    pub fn advance(&mut self, n: u64) -> Result<Option<Outcome>> {
        anyhow::ensure!(
            self.stopped.is_none(),
            "the run was stopped after step {}; resume it from its checkpoint",
            self.step()
        );
        let Some(lp) = self.lp.as_mut() else {
            anyhow::bail!(
                "the run is complete ({} steps); nothing left to step",
                self.run.d.steps
            );
        };
        let next = lp.next_step();
        let left = self.run.d.steps + 1 - next;
        anyhow::ensure!(
            n <= left,
            "{n} steps asked for, but only {left} are left of the configured run ({} steps; raise run.duration or run.steps)",
            self.run.d.steps
        );
        // step 0 (the initial state) counts as no step: `advance(0)` of a fresh run runs it
        let last = if next == 0 { n } else { next + n - 1 };
        if n == 0 && next > 0 {
            return Ok(None);
        }
        let d = self.run.d.clone();
        if let Some(out) = lp.advance(&mut self.run, &d, &self.dir, last, &self.opts)? {
            self.stopped = Some(out.clone());
            return Ok(Some(out));
        }
        if lp.next_step() > d.steps {
            if let Some(lp) = self.lp.take() {
                lp.finish(&d);
            }
            let wall = self.started.elapsed().as_secs_f64();
            finish_capsules(&self.loaded, &self.dir, &self.run, wall, self.opts.quiet)?;
        }
        Ok(None)
    }

    /// Stops the run after the step done last as SIGINT would: syncs the outputs and writes a
    /// checkpoint into the run's `checkpoints/` (to continue with [`Session::resume`] or
    /// `capsflow resume`); `signal` is the signal's number, if one asked.
    pub fn stop(&mut self, signal: Option<i32>) -> Result<Outcome> {
        let Some(lp) = self.lp.as_mut() else {
            anyhow::bail!("the run is complete; nothing to stop");
        };
        anyhow::ensure!(self.stopped.is_none(), "the run is already stopped");
        let out = lp.stop(&mut self.run, &self.dir, signal)?;
        self.stopped = Some(out.clone());
        Ok(out)
    }

    /// Writes a checkpoint of the state after [`Session::step`]: into the run's
    /// `checkpoints/` (as a scheduled one, keeping the newest three) when `path` is None, else
    /// to the file `path` (written to a temporary file and renamed). Stepping goes on.
    pub fn checkpoint(&mut self, path: Option<&Path>) -> Result<PathBuf> {
        let step = self.step();
        match path {
            None => driver::write_checkpoint(&mut self.run, &self.dir, step),
            Some(p) => {
                use driver::Stepper;
                self.run.sync_outputs()?;
                let bytes = self.run.checkpoint(step).to_bytes();
                let tmp = p.with_extension("tmp");
                std::fs::write(&tmp, &bytes)
                    .and_then(|()| std::fs::rename(&tmp, p))
                    .with_context(|| format!("writing the checkpoint {}", p.display()))?;
                Ok(p.to_path_buf())
            }
        }
    }
}
