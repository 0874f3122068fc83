//! The time loop shared by fluid-only and capsule runs: output, snapshot and checkpoint
//! cadences, starting fresh or from a checkpoint, stopping cleanly on SIGINT/SIGTERM, and
//! stopping with a diagnostic snapshot when the run goes unstable (issue 7).

use crate::io::checkpoint::{self, Checkpoint};
use crate::sim::stability::Instability;
use crate::units::Derived;
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};

/// What the loop needs from a run kind.
pub trait Stepper {
    /// Prepares step 0 of a fresh run (before its outputs).
    fn initial(&mut self) -> Result<()>;
    /// Advances from `step − 1` to `step`.
    fn step(&mut self, step: u64) -> Result<()>;
    /// Writes the CSV rows of `step` (and checks stability); returns a progress message.
    fn output(&mut self, step: u64) -> Result<String>;
    /// Writes the VTK snapshots of `step`.
    fn snapshot(&mut self, step: u64) -> Result<()>;
    /// Writes the current (failing) state into `dir` (existing): the fluid `.vti` and, with
    /// capsules, the membranes `.vtp`; returns the files written.
    fn diagnostic(&mut self, dir: &Path) -> Result<Vec<PathBuf>>;
    /// Forces the rows written so far to disk.
    fn sync_outputs(&mut self) -> Result<()>;
    /// What the current (failing) state shows about the cause of an instability beyond the
    /// check that stopped it ([`Instability::diagnosis`]); after [`Stepper::diagnostic`].
    fn diagnosis(&self) -> Option<String> {
        None
    }
    /// The state after `step`.
    fn checkpoint(&mut self, step: u64) -> Checkpoint;
    /// Lattice cells (for MLUPS).
    fn cells(&self) -> usize;
}

/// Options of `run` and `resume`.
#[derive(Clone, Debug, Default)]
pub struct RunOptions {
    pub quiet: bool,
    /// Stop after this step with a checkpoint, as a signal would (`--stop-at-step`).
    pub stop_at: Option<u64>,
    /// Refuse a fresh run whose plan has warnings (`run --strict`, [`super::plan`]).
    pub strict: bool,
    /// Run the fluid on this device instead of the configuration's `domain.device`
    /// (`resume --device`; a checkpoint resumes on either).
    pub device: Option<crate::config::Device>,
}

/// How a run ended.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    /// All steps done.
    Finished,
    /// Stopped early after `step` by a signal (`signal` = its number) or `--stop-at-step`
    /// (`signal` = None), with a checkpoint at `checkpoint`.
    Stopped {
        step: u64,
        signal: Option<i32>,
        checkpoint: PathBuf,
    },
}

/// The folder of a run's diagnostic snapshot (written when it goes unstable).
pub fn diagnostic_dir(dir: &Path) -> PathBuf {
    dir.join("diagnostic")
}

/// The folder of a run's checkpoints.
pub fn checkpoint_dir(dir: &Path) -> PathBuf {
    dir.join("checkpoints")
}

fn signal_number() -> &'static Arc<AtomicUsize> {
    static SIG: OnceLock<Arc<AtomicUsize>> = OnceLock::new();
    SIG.get_or_init(|| Arc::new(AtomicUsize::new(0)))
}

/// Makes SIGINT and SIGTERM request a clean stop: the loop finishes its step, writes a
/// checkpoint and returns [`Outcome::Stopped`]. A second signal ends the process at once.
pub fn install_signal_handlers() -> Result<()> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    static ONCE: OnceLock<()> = OnceLock::new();
    if ONCE.get().is_some() {
        return Ok(());
    }
    let seen = Arc::new(AtomicBool::new(false));
    for sig in [SIGINT, SIGTERM] {
        // Registered first, so it runs before `seen` is set: exits on the second signal.
        signal_hook::flag::register_conditional_shutdown(sig, 128 + sig, Arc::clone(&seen))
            .context("installing signal handlers")?;
        signal_hook::flag::register(sig, Arc::clone(&seen))
            .context("installing signal handlers")?;
        signal_hook::flag::register_usize(sig, Arc::clone(signal_number()), sig as usize)
            .context("installing signal handlers")?;
    }
    let _ = ONCE.set(());
    Ok(())
}

/// The signal that asked the run to stop, if any.
fn pending_signal() -> Option<i32> {
    match signal_number().load(Ordering::Relaxed) {
        0 => None,
        s => Some(s as i32),
    }
}

/// Runs steps `first..=d.steps` (`first` = 0 for a fresh run, checkpoint step + 1 after a
/// resume) with outputs every `output_every_steps` and at the last step, snapshots every
/// `vtk_every_steps`, checkpoints every `checkpoint_every_steps` and at the last step, and a
/// checkpoint before stopping early.
pub fn drive(
    st: &mut dyn Stepper,
    d: &Derived,
    dir: &Path,
    first: u64,
    opts: &RunOptions,
) -> Result<Outcome> {
    let mut run = Loop::start(st, d, dir, first, opts)?;
    if let Some(stopped) = run.advance(st, d, dir, d.steps, opts)? {
        return Ok(stopped);
    }
    run.finish(d);
    Ok(Outcome::Finished)
}

/// The state of [`drive`]'s loop between steps, so that a caller can advance a run a few
/// steps at a time (the Python stepping API, `sim.step(n)`) through exactly the sequence of
/// steps, outputs, snapshots and checkpoints that [`drive`] runs in one go.
pub struct Loop {
    bar: indicatif::ProgressBar,
    t0: std::time::Instant,
    log: BatchLog,
    cells: f64,
    first: u64,
    next: u64,
    message: String,
}

impl Loop {
    /// Prepares steps `first..=d.steps`: a fresh run (`first` = 0) first removes the
    /// checkpoints and diagnostic of an earlier run in `dir`.
    pub fn start(
        st: &dyn Stepper,
        d: &Derived,
        dir: &Path,
        first: u64,
        opts: &RunOptions,
    ) -> Result<Self> {
        let root = crate::parallel::is_root();
        if first == 0 && root {
            // A fresh run into a used folder: checkpoints of an earlier run must not be resumed.
            if let Ok(old) = checkpoint::list(&checkpoint_dir(dir)) {
                for (_, p) in old {
                    std::fs::remove_file(&p)
                        .with_context(|| format!("removing the old checkpoint {}", p.display()))?;
                }
            }
            // Nor should the diagnostic of an earlier run that failed be taken for this one's.
            let diag = diagnostic_dir(dir);
            if diag.exists() {
                std::fs::remove_dir_all(&diag)
                    .with_context(|| format!("removing the old {}", diag.display()))?;
            }
        }
        let bar = progress_bar(d.steps, opts.quiet || !root);
        bar.set_position(first.saturating_sub(1));
        let log = BatchLog::new(
            d,
            first,
            !opts.quiet && root && !std::io::IsTerminal::is_terminal(&std::io::stderr()),
        );
        Ok(Self {
            bar,
            t0: std::time::Instant::now(),
            log,
            cells: st.cells() as f64,
            first,
            next: first,
            message: String::new(),
        })
    }

    /// The step the next [`Loop::advance`] runs first (`d.steps + 1` when all are done).
    pub fn next_step(&self) -> u64 {
        self.next
    }

    /// The stepper's message of the latest output step (⟨D⟩, μ_r), empty before the first.
    pub fn message(&self) -> &str {
        &self.message
    }

    /// Runs the steps from [`Loop::next_step`] to `last` (at most `d.steps`), each with its
    /// outputs, snapshot and checkpoint; returns the outcome when a signal or
    /// `opts.stop_at` stopped the run early (with a checkpoint), else None.
    pub fn advance(
        &mut self,
        st: &mut dyn Stepper,
        d: &Derived,
        dir: &Path,
        last: u64,
        opts: &RunOptions,
    ) -> Result<Option<Outcome>> {
        let root = crate::parallel::is_root();
        let ck_every = d.checkpoint_every_steps;
        let first = self.first;
        while self.next <= last.min(d.steps) {
            let step = self.next;
            let advanced = if step == 0 {
                st.initial()
            } else {
                st.step(step)
            };
            advanced.map_err(|e| diagnose(st, dir, e))?;
            self.next = step + 1;
            // the plan's wall-time estimate, from the first steps' timing
            if step == first + ESTIMATE_AFTER && step < d.steps && !opts.quiet && root {
                let per = self.t0.elapsed().as_secs_f64() / (ESTIMATE_AFTER + 1) as f64;
                eprintln!(
                    "estimate: {:.3} s per step, wall time about {} for the {} steps left",
                    per,
                    clock(per * (d.steps - step) as f64),
                    d.steps - step
                );
            }
            if super::is_output(step, d.output_every_steps, d.steps) {
                let msg = st.output(step).map_err(|e| diagnose(st, dir, e))?;
                let el = self.t0.elapsed().as_secs_f64().max(1e-9);
                let mlups = self.cells * (step + 1 - first) as f64 / el / 1e6;
                self.bar.set_position(step);
                self.log.progress(d, step, &msg);
                self.bar.set_message(format!("{msg}  {mlups:.1} MLUPS"));
                self.message = msg;
            }
            if d.vtk_every_steps > 0 && step.is_multiple_of(d.vtk_every_steps) {
                st.snapshot(step)?;
            }
            // All ranks of a distributed run stop at the same step.
            let signal = crate::parallel::agree_signal(pending_signal());
            let stop = step < d.steps && (signal.is_some() || opts.stop_at == Some(step));
            let scheduled = ck_every > 0 && (step.is_multiple_of(ck_every) || step == d.steps);
            if stop {
                return self.stop(st, dir, signal).map(Some);
            }
            if scheduled {
                write_checkpoint(st, dir, step)?;
            }
        }
        Ok(None)
    }

    /// Stops the run after the step done last, as a signal would: syncs the outputs, writes a
    /// checkpoint and returns [`Outcome::Stopped`] with `signal` (None: asked for, as with
    /// `--stop-at-step`). Used by [`Loop::advance`] and by callers that notice an interrupt
    /// of their own (Ctrl-C in a Python notebook).
    pub fn stop(
        &mut self,
        st: &mut dyn Stepper,
        dir: &Path,
        signal: Option<i32>,
    ) -> Result<Outcome> {
        anyhow::ensure!(
            self.next > 0,
            "no step has been run yet: nothing to checkpoint"
        );
        let step = self.next - 1;
        let path = write_checkpoint(st, dir, step)?;
        self.bar.finish_and_clear();
        Ok(Outcome::Stopped {
            step,
            signal,
            checkpoint: path,
        })
    }

    /// Ends a run whose steps are all done: clears the progress bar, prints the batch log's
    /// last line.
    pub fn finish(self, d: &Derived) {
        self.bar.finish_and_clear();
        self.log.finish(d);
    }
}

/// Syncs the outputs and writes the checkpoint of `step` (collective: the populations are
/// gathered; rank 0 writes it); returns its path (the checkpoint folder on other ranks).
pub(crate) fn write_checkpoint(st: &mut dyn Stepper, dir: &Path, step: u64) -> Result<PathBuf> {
    st.sync_outputs()?;
    let ck = st.checkpoint(step);
    if crate::parallel::is_root() {
        ck.write(&checkpoint_dir(dir))
            .with_context(|| format!("writing the checkpoint of step {step}"))
    } else {
        Ok(checkpoint_dir(dir))
    }
}

/// Steps timed before the wall-time estimate is printed.
const ESTIMATE_AFTER: u64 = 20;

/// Plain progress lines for batch jobs (stderr not a terminal, where the bar is not drawn):
/// one at the start, one at most every `run.progress_every_s` seconds at an output step, one
/// at the end: step, t/t*, steps/s, ETA and the stepper's message (⟨D⟩, μ_r).
struct BatchLog {
    on: bool,
    first: u64,
    t0: std::time::Instant,
    last: std::time::Instant,
}

impl BatchLog {
    fn new(d: &Derived, first: u64, on: bool) -> Self {
        if on {
            let unit = match &d.capsule {
                Some(cd) => format!(", t* = {:.0} steps", cd.t_star),
                None => String::new(),
            };
            eprintln!(
                "start: steps {first} to {}{unit}, a progress line every {} s",
                d.steps, d.progress_every_s
            );
        }
        let now = std::time::Instant::now();
        Self {
            on,
            first,
            t0: now,
            last: now,
        }
    }

    fn line(&self, d: &Derived, step: u64, msg: &str) -> String {
        let el = self.t0.elapsed().as_secs_f64().max(1e-9);
        let rate = (step + 1 - self.first.min(step + 1)) as f64 / el;
        let eta = if rate > 0.0 {
            (d.steps - step) as f64 / rate
        } else {
            f64::INFINITY
        };
        let time = match &d.capsule {
            Some(_) => format!(" (t/t* = {:.3})", d.time_of(step)),
            None => String::new(),
        };
        format!(
            "step {step}/{}{time}  {}  ETA {}  {msg}",
            d.steps,
            rate_text(rate),
            clock(eta)
        )
    }

    fn progress(&mut self, d: &Derived, step: u64, msg: &str) {
        if self.on && self.last.elapsed().as_secs_f64() >= d.progress_every_s {
            self.last = std::time::Instant::now();
            eprintln!("{}", self.line(d, step, msg));
        }
    }

    fn finish(&self, d: &Derived) {
        if self.on {
            eprintln!(
                "finished: {} steps in {}",
                d.steps + 1 - self.first.min(d.steps + 1),
                clock(self.t0.elapsed().as_secs_f64())
            );
        }
    }
}

/// Steps per second with three significant digits.
fn rate_text(r: f64) -> String {
    let digits = if r >= 100.0 {
        0
    } else if r >= 10.0 {
        1
    } else {
        2
    };
    format!("{r:.digits$} steps/s")
}

/// Seconds as h:mm:ss.
fn clock(s: f64) -> String {
    if !s.is_finite() {
        return "?".into();
    }
    let s = s.round() as u64;
    format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
}

/// When `e` is an [`Instability`]: forces the outputs written so far to disk and writes the
/// diagnostic snapshot (`DIR/diagnostic/`: the stepper's files and `diagnostic.json` with the
/// instability), then returns it with the snapshot's folder (or why it could not be
/// written). Any other error passes through unchanged.
fn diagnose(st: &mut dyn Stepper, dir: &Path, e: anyhow::Error) -> anyhow::Error {
    let Some(inst) = e.downcast_ref::<Instability>() else {
        return e;
    };
    let mut inst = inst.clone();
    let mut problems = Vec::new();
    if let Err(se) = st.sync_outputs() {
        problems.push(format!("syncing the outputs: {se:#}"));
    }
    let diag = diagnostic_dir(dir);
    if !crate::parallel::is_root() {
        // The stepper's gathers are collective; every rank writes its snapshot piece, rank 0
        // the rest.
        let _ = std::fs::create_dir_all(&diag);
        let _ = st.diagnostic(&diag);
        return inst.into();
    }
    let written = std::fs::create_dir_all(&diag)
        .with_context(|| format!("creating {}", diag.display()))
        .and_then(|()| st.diagnostic(&diag))
        .and_then(|files| {
            inst.diagnosis = st.diagnosis();
            let json = serde_json::json!({
                "instability": &inst,
                "files": files.iter().map(|f| f.display().to_string()).collect::<Vec<_>>(),
                "message": inst.to_string(),
            });
            let path = diag.join("diagnostic.json");
            std::fs::write(&path, serde_json::to_string_pretty(&json)?)
                .with_context(|| format!("writing {}", path.display()))
        });
    match written {
        Ok(()) => inst.snapshot = Some(diag),
        Err(de) => problems.push(format!("{de:#}")),
    }
    if !problems.is_empty() {
        inst.snapshot_error = Some(problems.join("; "));
    }
    inst.into()
}

fn progress_bar(steps: u64, quiet: bool) -> indicatif::ProgressBar {
    if quiet {
        return indicatif::ProgressBar::hidden();
    }
    // Drawn on stderr only when it is a terminal (indicatif hides it otherwise).
    let bar = indicatif::ProgressBar::new(steps);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} steps  {per_sec}  ETA {eta}  {msg}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    bar
}

/// The newest checkpoint of a run folder that verifies, falling back to older ones (each
/// damaged one is reported on stderr).
pub fn find_checkpoint(dir: &Path) -> Result<(PathBuf, Checkpoint)> {
    let cdir = checkpoint_dir(dir);
    let (found, skipped) = checkpoint::newest_valid(&cdir).with_context(|| {
        format!(
            "no checkpoints in {} (was the run started with run.checkpoint_every?)",
            cdir.display()
        )
    })?;
    for (p, e) in &skipped {
        eprintln!("warning: skipping checkpoint {}: {e}", p.display());
    }
    found.with_context(|| {
        if skipped.is_empty() {
            format!("no checkpoint in {}", cdir.display())
        } else {
            format!(
                "no valid checkpoint in {}: all {} are damaged",
                cdir.display(),
                skipped.len()
            )
        }
    })
}

/// A new end for a resumed run (`capsflow resume --steps N` or `--duration T`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RunLength {
    /// `run.steps`: the last step.
    Steps(u64),
    /// `run.duration`: the end time in t* (runs with capsules).
    Duration(f64),
}

/// A checkpoint's stored configuration text as a table.
fn stored_table(config: &str) -> Result<toml::Table> {
    config
        .parse()
        .context("the configuration stored in the checkpoint")
}

/// Section `name` of a stored configuration, created empty where it is missing.
fn section_mut<'a>(table: &'a mut toml::Table, name: &str) -> Result<&'a mut toml::Table> {
    table
        .entry(name)
        .or_insert_with(|| toml::Value::Table(Default::default()))
        .as_table_mut()
        .with_context(|| format!("the stored configuration's `{name}` is not a table"))
}

/// The checkpoint's configuration with `[run]` ending at `length` instead: whichever of
/// `steps` and `duration` the run had is replaced, everything else stays as it was.
pub fn extend_config(config: &str, length: RunLength) -> Result<String> {
    let mut table = stored_table(config)?;
    let run = section_mut(&mut table, "run")?;
    run.remove("steps");
    run.remove("duration");
    match length {
        RunLength::Steps(n) => {
            let n = i64::try_from(n).context("--steps: too large")?;
            run.insert("steps".into(), toml::Value::Integer(n));
        }
        RunLength::Duration(t) => {
            run.insert("duration".into(), toml::Value::Float(t));
        }
    }
    toml::to_string(&table).context("serialising the extended configuration")
}

/// `--steps n` for the run of the stored configuration `config`: the same, or, where the run
/// counts in t* (`run.duration`, so that its output, VTK and checkpoint intervals are in t*
/// too), the duration n/t* that ends at step n (checked once the new configuration is parsed).
fn steps_as_length(config: &str, path: &Path, n: u64) -> Result<RunLength> {
    if !stored_table(config)?
        .get("run")
        .and_then(|r| r.as_table())
        .is_some_and(|r| r.contains_key("duration"))
    {
        return Ok(RunLength::Steps(n));
    }
    let loaded = crate::config::parse(
        config,
        &format!("the configuration in {}", path.display()),
        &[],
    )?;
    let d = crate::units::Derived::from_config(&loaded.config);
    let t_star = d.capsule.as_ref().map_or(0.0, |c| c.t_star);
    anyhow::ensure!(t_star > 0.0, "--steps: the run has no capillary time t*");
    Ok(RunLength::Duration(n as f64 / t_star))
}

/// The checkpoint configuration `config` with `domain.collision = "bgk"` where it names no
/// collision: checkpoints written before the collision could be chosen (and TRT became the
/// default) ran BGK, and go on with it. Runs since then store the collision they use
/// ([`crate::sim::config_text`]).
pub fn collision_of_older_checkpoints(config: &str) -> Result<String> {
    let mut table = stored_table(config)?;
    let domain = section_mut(&mut table, "domain")?;
    if domain.contains_key("collision") {
        return Ok(config.to_string());
    }
    domain.insert(
        "collision".into(),
        crate::config::Collision::Bgk.name().into(),
    );
    toml::to_string(&table).context("serialising the configuration")
}

/// The configuration a run resumes with: the checkpoint's, or with `length` its `[run]`
/// ending there instead ([`extend_config`]; then `ck.config` is updated, so that the
/// checkpoints to come carry it, and so is `dir/config.resolved.toml`). The new end must lie
/// after the checkpoint's step.
pub fn checkpoint_config(
    dir: &Path,
    path: &Path,
    ck: &mut Checkpoint,
    length: Option<RunLength>,
    opts: &RunOptions,
) -> Result<crate::config::Loaded> {
    ck.config = collision_of_older_checkpoints(&ck.config)?;
    let (length, asked_steps) = match length {
        Some(RunLength::Steps(n)) => (Some(steps_as_length(&ck.config, path, n)?), Some(n)),
        other => (other, None),
    };
    if let Some(length) = length {
        ck.config = extend_config(&ck.config, length)?;
    }
    let mut loaded = crate::config::parse(
        &ck.config,
        &format!("the configuration in {}", path.display()),
        &[],
    )
    .map_err(|e| match length {
        Some(_) => anyhow::anyhow!("--steps/--duration: {e}"),
        None => anyhow::Error::from(e),
    })?;
    if let Some(device) = opts.device {
        loaded.config.domain.device = device;
    }
    if length.is_some() {
        let d = crate::units::Derived::from_config(&loaded.config);
        if let Some(n) = asked_steps {
            anyhow::ensure!(
                d.steps == n,
                "--steps {n}: this run counts its length in t* (run.duration), and step {n} is \
                 no whole number of its steps; give --duration instead"
            );
        }
        anyhow::ensure!(
            d.steps > ck.step,
            "--steps/--duration: the new end (step {}) must lie after the checkpoint's step \
             {}; a run cannot be shortened",
            d.steps,
            ck.step
        );
        if crate::parallel::is_root() {
            // the folder describes the run as it now goes on
            crate::sim::write_resolved(dir, &loaded, &d)?;
            if !opts.quiet {
                eprintln!("extending the run to step {}", d.steps);
            }
        }
    }
    Ok(loaded)
}

/// `capsflow resume DIR`: continues the run of `dir` from its newest valid checkpoint to the end.
pub fn resume(dir: &Path, opts: &RunOptions) -> Result<Outcome> {
    resume_to(dir, opts, None)
}

/// `capsflow resume DIR [--steps N | --duration T]`: as [`resume`], and with a `length` the
/// run goes on to that new end instead of the one it was started with, also when it had
/// finished. The checkpoints written from then on, `config.resolved.toml`, the summary and
/// the fit carry the new end; every output row already written is kept, and the steps run
/// are the same as those of a run asked for the new length from the start (a test).
pub fn resume_to(dir: &Path, opts: &RunOptions, length: Option<RunLength>) -> Result<Outcome> {
    let (path, mut ck) = find_checkpoint(dir)?;
    if !opts.quiet {
        eprintln!("resuming from {} (step {})", path.display(), ck.step);
    }
    let loaded = checkpoint_config(dir, &path, &mut ck, length, opts)?;
    // a finished run stays as it is: nothing to continue, and its outputs (and wall-clock
    // time) are not rewritten
    let steps = crate::units::Derived::from_config(&loaded.config).steps;
    let summary_steps = std::fs::read_to_string(dir.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| v["steps"].as_u64());
    let summarised = summary_steps == Some(steps);
    let capsules = loaded.config.capsule.is_some();
    // A run killed after its last checkpoint but before its end-of-run outputs were all
    // written: without the summary (written first) it continues as any other, with no steps
    // left, and writes them; without only the fit (written after the summary) the fit is made
    // from the rows. Nothing already written is lost or changed.
    let unfinished_end = ck.step == steps && !summarised;
    if summarised && capsules && !dir.join("fit.csv").exists() {
        if crate::parallel::is_root() {
            crate::analysis::summary::fit_run(dir, opts.quiet)?;
        }
        return Ok(Outcome::Finished);
    }
    if (ck.step >= steps || summarised) && !unfinished_end {
        if crate::parallel::is_root() {
            eprintln!(
                "{}: already complete ({steps} steps); nothing changed",
                dir.display()
            );
        }
        return Ok(Outcome::Finished);
    }
    if unfinished_end && crate::parallel::is_root() && !opts.quiet {
        eprintln!("{}: writing the end-of-run outputs", dir.display());
    }
    let base = PathBuf::from(&ck.base);
    if capsules {
        super::capsule_run::run_capsules_from(&loaded, dir, &base, Some(ck), opts)
    } else {
        super::run_fluid_from(&loaded, dir, Some(ck), opts)
    }
    .with_context(|| format!("resuming from {}", path.display()))
}

/// Checks that a checkpoint fits the fluid built from its configuration and loads its
/// populations.
pub fn restore_fluid(fl: &mut dyn super::FluidSolver, ck: &Checkpoint) -> Result<()> {
    let size = fl.size().map(|n| n as u64);
    anyhow::ensure!(
        ck.size == size && ck.precision == fl.precision(),
        "checkpoint holds a {:?} {} lattice, the configuration a {:?} {} one",
        ck.size,
        ck.precision,
        size,
        fl.precision()
    );
    fl.import_populations(&ck.populations, ck.step)
        .map_err(|e| anyhow::anyhow!("checkpoint: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checkpoints_that_name_no_collision_resume_with_bgk_and_new_ones_name_theirs() {
        let old = "[domain]\nsize = [8, 6, 10]\ntau = 0.8\n\n[flow]\nshear_rate = 1e-3\n\n\
                   [run]\nsteps = 100\noutput_every = 10\n";
        let text = collision_of_older_checkpoints(old).unwrap();
        let l = crate::config::parse(&text, "t.toml", &[]).unwrap();
        assert_eq!(l.config.domain.collision, crate::config::Collision::Bgk);
        // A fresh run's checkpoint text names the (default) collision, which then stays.
        let fresh = crate::config::parse(old, "t.toml", &[]).unwrap();
        assert_eq!(fresh.config.domain.collision, crate::config::Collision::Trt);
        let stored = crate::sim::config_text(&fresh, None).unwrap();
        assert_eq!(collision_of_older_checkpoints(&stored).unwrap(), stored);
        let l = crate::config::parse(&stored, "t.toml", &[]).unwrap();
        assert_eq!(l.config.domain.collision, crate::config::Collision::Trt);
    }
}
