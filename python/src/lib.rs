//! `capsflow._native`: the Rust side of the Python package `capsflow` (issue 21).
//!
//! A thin layer over the capsflow crate: the command line ([`cli_main`]), a run that Python
//! steps ([`Session`], over [`capsflow::sim::session::Session`], the same stepper and loop as
//! `capsflow run`), fluid-only runs, sweeps and the `.vtp` reader. The Python modules of the
//! package (`capsflow/*.py`) build the user-facing API on it: NumPy arrays from the byte
//! buffers returned here, DataFrames, plots, progress bars.
//!
//! Two rules hold for every function here:
//! - a panic never crosses into Python: each body runs under [`guarded`], which turns a panic
//!   into `capsflow.CapsflowError` (the message says it is a bug);
//! - every error becomes a Python exception of `capsflow.errors` ([`to_py`]): a configuration
//!   error `ConfigError` (with the key it names), an instability `InstabilityError` (with its
//!   diagnostic fields), anything else `CapsflowError`.

use capsflow::config::{ConfigError, Loaded};
use capsflow::sim::driver::{Outcome, RunOptions};
use capsflow::sim::session::Session as RunSession;
use capsflow::sim::stability::Instability;
use pyo3::exceptions::{PyKeyboardInterrupt, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// A panic caught at the boundary, with its message.
#[derive(Debug)]
struct Panicked(String);

impl std::fmt::Display for Panicked {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "internal error (a bug in capsflow, please report it): {}",
            self.0
        )
    }
}

impl std::error::Error for Panicked {}

/// Runs `f`, turning a panic into an error, so that none unwinds into Python.
fn guarded<T>(f: impl FnOnce() -> anyhow::Result<T>) -> anyhow::Result<T> {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)) {
        Ok(r) => r,
        Err(p) => {
            let msg = p
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "a panic without a message".into());
            Err(anyhow::Error::new(Panicked(msg)))
        }
    }
}

/// The Python exception for an error: `capsflow.errors.InstabilityError(message, json)` for
/// an [`Instability`] anywhere in its chain, `ConfigError(message)` for a [`ConfigError`] or
/// any message about a configuration key (`config key `…``, as the build's placement checks
/// phrase them), else `CapsflowError(message)`. The message is the whole chain, as the CLI
/// prints it.
fn to_py(py: Python<'_>, e: anyhow::Error) -> PyErr {
    let msg = format!("{e:#}");
    let made = (|| -> PyResult<PyErr> {
        let errors = py.import("capsflow.errors")?;
        let exc = if let Some(inst) = e.chain().find_map(|c| c.downcast_ref::<Instability>()) {
            let json = serde_json::to_string(inst).unwrap_or_else(|_| "{}".into());
            errors
                .getattr("InstabilityError")?
                .call1((msg.clone(), json))?
        } else if e.chain().any(|c| c.downcast_ref::<ConfigError>().is_some())
            || msg.contains("config key `")
        {
            errors.getattr("ConfigError")?.call1((msg.clone(),))?
        } else {
            errors.getattr("CapsflowError")?.call1((msg.clone(),))?
        };
        Ok(PyErr::from_value(exc))
    })();
    made.unwrap_or_else(|_| PyRuntimeError::new_err(msg))
}

/// [`guarded`] with the GIL released (other Python threads run meanwhile), the error mapped
/// by [`to_py`].
fn detached<T: Send>(py: Python<'_>, f: impl FnOnce() -> anyhow::Result<T> + Send) -> PyResult<T> {
    py.detach(|| guarded(f)).map_err(|e| to_py(py, e))
}

/// A thread pool of `threads` workers (None or 0: one per core). Each run installs its own,
/// so runs with different thread counts can follow each other in one process (the CLI's
/// `--threads` sets rayon's global pool, which can be set only once).
fn pool(threads: Option<usize>) -> anyhow::Result<Arc<rayon::ThreadPool>> {
    anyhow::ensure!(threads != Some(0), "threads must be at least 1");
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.unwrap_or(0))
        .build()
        .map_err(|e| anyhow::anyhow!("starting the thread pool: {e}"))?;
    Ok(Arc::new(pool))
}

/// A configuration from a TOML file (`path`; relative mesh paths are then relative to its
/// folder) or from a JSON object with the TOML's structure (`json`: a Python dict, relative
/// paths relative to the working folder), with `--set` overrides.
fn load_config(
    path: Option<&str>,
    json: Option<&str>,
    overrides: &[String],
) -> anyhow::Result<(Loaded, PathBuf)> {
    match (path, json) {
        (Some(p), None) => {
            let p = Path::new(p);
            let loaded = capsflow::config::load(p, overrides)?;
            Ok((loaded, p.parent().map(PathBuf::from).unwrap_or_default()))
        }
        (None, Some(j)) => {
            let value: serde_json::Value = serde_json::from_str(j)
                .map_err(|e| ConfigError(format!("the configuration dict: {e}")))?;
            let table: toml::Table = toml::Value::try_from(value)
                .ok()
                .and_then(|v| v.try_into().ok())
                .ok_or_else(|| {
                    ConfigError(
                        "the configuration dict: not representable as TOML (None values, or \
                         not a dict of sections)"
                            .into(),
                    )
                })?;
            let text = toml::to_string(&table)
                .map_err(|e| ConfigError(format!("the configuration dict: {e}")))?;
            let loaded = capsflow::config::parse(&text, "the configuration dict", overrides)?;
            Ok((loaded, PathBuf::new()))
        }
        _ => Err(anyhow::anyhow!("give exactly one of a path and a dict")),
    }
}

/// `capsflow ARGS…`: the command line with the argument vector `argv` (its first item the
/// program name); `exe` is the `capsflow` command that `sweep` starts its points with (the
/// package's console script, as this process is the Python interpreter). Usage errors, help
/// and a run stopped by a signal end the process as the binary does.
#[pyfunction]
#[pyo3(signature = (argv, exe=None))]
fn cli_main(py: Python<'_>, argv: Vec<String>, exe: Option<String>) -> PyResult<()> {
    detached(py, move || {
        capsflow::cli::main_from(argv, exe.map(PathBuf::from))
    })
}

/// Runs a configuration without capsules (fluid only) into `out` to its end; `config_path` or
/// `config_json` as for [`Session::start`].
#[pyfunction]
#[pyo3(signature = (out, config_path=None, config_json=None, overrides=Vec::new(), threads=None, quiet=true))]
fn run_fluid(
    py: Python<'_>,
    out: String,
    config_path: Option<String>,
    config_json: Option<String>,
    overrides: Vec<String>,
    threads: Option<usize>,
    quiet: bool,
) -> PyResult<()> {
    detached(py, move || {
        let (loaded, _) = load_config(config_path.as_deref(), config_json.as_deref(), &overrides)?;
        anyhow::ensure!(
            loaded.config.capsule.is_none(),
            "run_fluid is for configurations without [capsule]"
        );
        let opts = RunOptions {
            quiet,
            ..Default::default()
        };
        let pool = pool(threads)?;
        pool.install(|| capsflow::sim::run_fluid_from(&loaded, Path::new(&out), None, &opts))?;
        Ok(())
    })
}

/// Whether a configuration has capsules (`[capsule]`); checks it as a run would.
#[pyfunction]
#[pyo3(signature = (config_path=None, config_json=None, overrides=Vec::new()))]
fn has_capsules(
    py: Python<'_>,
    config_path: Option<String>,
    config_json: Option<String>,
    overrides: Vec<String>,
) -> PyResult<bool> {
    detached(py, move || {
        let (loaded, _) = load_config(config_path.as_deref(), config_json.as_deref(), &overrides)?;
        Ok(loaded.config.capsule.is_some())
    })
}

/// Runs the sweep `file` into `out` (`capsflow sweep`), its points started as `exe run …`;
/// returns the report as JSON.
#[pyfunction]
#[pyo3(signature = (file, out, exe, jobs=1, threads=1, quiet=true))]
fn sweep(
    py: Python<'_>,
    file: String,
    out: String,
    exe: String,
    jobs: usize,
    threads: usize,
    quiet: bool,
) -> PyResult<String> {
    detached(py, move || {
        let opts = capsflow::sweep::SweepOptions {
            exe: exe.into(),
            jobs,
            threads,
            quiet,
            device: None,
        };
        let r = capsflow::sweep::run_sweep(Path::new(&file), Path::new(&out), &opts)?;
        Ok(serde_json::json!({
            "points": r.points,
            "skipped": r.skipped,
            "ran": r.ran,
            "resumed": r.resumed,
            "failed": r.failed,
            "signal": r.signal,
            "rows": r.rows,
        })
        .to_string())
    })
}

/// Reads a membrane snapshot (`.vtp`, or the `.pvtp` of a distributed run) with the crate's
/// own reader: (points as little-endian f64 bytes, triangles as u32 bytes, the capsule of
/// each point as i64 bytes or None, [(face field name, f64 bytes)]).
#[pyfunction]
#[allow(clippy::type_complexity)]
fn read_vtp<'py>(
    py: Python<'py>,
    path: String,
) -> PyResult<(
    Bound<'py, PyBytes>,
    Bound<'py, PyBytes>,
    Option<Bound<'py, PyBytes>>,
    Vec<(String, Bound<'py, PyBytes>)>,
)> {
    let s = detached(py, move || {
        Ok(capsflow::io::vtp_read::read_surface(Path::new(&path))?)
    })?;
    let fields = s
        .cell_fields
        .iter()
        .map(|(n, v)| (n.clone(), f64_bytes(py, v.iter().copied())))
        .collect();
    Ok((
        f64_bytes(py, s.points.iter().flatten().copied()),
        PyBytes::new(
            py,
            &s.triangles
                .iter()
                .flatten()
                .flat_map(|v| v.to_le_bytes())
                .collect::<Vec<u8>>(),
        ),
        s.capsule.as_ref().map(|c| {
            PyBytes::new(
                py,
                &c.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>(),
            )
        }),
        fields,
    ))
}

/// Little-endian f64 bytes (NumPy reads them with `frombuffer(..., "<f8")`, a copy).
fn f64_bytes(py: Python<'_>, v: impl Iterator<Item = f64>) -> Bound<'_, PyBytes> {
    let b: Vec<u8> = v.flat_map(f64::to_le_bytes).collect();
    PyBytes::new(py, &b)
}

/// A run with capsules that Python advances step by step (`capsflow.Simulation`), writing
/// the outputs of `capsflow run` into its folder as it goes.
#[pyclass(module = "capsflow._native")]
struct Session {
    inner: Mutex<RunSession>,
    pool: Arc<rayon::ThreadPool>,
}

impl Session {
    /// Runs `f` on the locked session with the GIL released.
    fn with<T: Send>(
        &self,
        py: Python<'_>,
        f: impl FnOnce(&mut RunSession) -> anyhow::Result<T> + Send,
    ) -> PyResult<T> {
        let pool = self.pool.clone();
        detached(py, || {
            let mut s = self.inner.lock().map_err(|_| {
                anyhow::anyhow!(
                    "the simulation was left in an unknown state by an earlier internal error"
                )
            })?;
            let s: &mut RunSession = &mut s;
            pool.install(|| f(s))
        })
    }

    /// Reads the locked session (with the GIL held: for quick accessors).
    fn read<T>(
        &self,
        py: Python<'_>,
        f: impl FnOnce(&RunSession) -> anyhow::Result<T>,
    ) -> PyResult<T> {
        guarded(|| {
            let s = self.inner.lock().map_err(|_| {
                anyhow::anyhow!(
                    "the simulation was left in an unknown state by an earlier internal error"
                )
            })?;
            f(&s)
        })
        .map_err(|e| to_py(py, e))
    }

    fn capsule(s: &RunSession, c: usize) -> anyhow::Result<std::ops::Range<usize>> {
        let caps = &s.system().capsules;
        anyhow::ensure!(
            c < caps.len(),
            "capsule {c} does not exist: the run has {}",
            caps.len()
        );
        Ok(caps.node_range(c))
    }
}

/// An outcome as a dict for Python: {"step", "signal", "checkpoint"} of a stopped run.
fn outcome_dict<'py>(py: Python<'py>, o: &Outcome) -> PyResult<Option<Bound<'py, PyDict>>> {
    match o {
        Outcome::Finished => Ok(None),
        Outcome::Stopped {
            step,
            signal,
            checkpoint,
        } => {
            let d = PyDict::new(py);
            d.set_item("step", step)?;
            d.set_item("signal", signal)?;
            d.set_item("checkpoint", checkpoint.display().to_string())?;
            Ok(Some(d))
        }
    }
}

#[pymethods]
impl Session {
    /// Starts a fresh run into `out` (as `capsflow run CONFIG --out OUT --set …`) and runs its
    /// step 0. The configuration is a TOML file (`config_path`) or a JSON object with the
    /// TOML's structure (`config_json`).
    #[staticmethod]
    #[pyo3(signature = (out, config_path=None, config_json=None, overrides=Vec::new(), threads=None, quiet=true))]
    fn start(
        py: Python<'_>,
        out: String,
        config_path: Option<String>,
        config_json: Option<String>,
        overrides: Vec<String>,
        threads: Option<usize>,
        quiet: bool,
    ) -> PyResult<Self> {
        detached(py, move || {
            let (loaded, base) =
                load_config(config_path.as_deref(), config_json.as_deref(), &overrides)?;
            let pool = pool(threads)?;
            let opts = RunOptions {
                quiet,
                ..Default::default()
            };
            let s = pool.install(|| RunSession::start(loaded, Path::new(&out), &base, opts))?;
            Ok(Self {
                inner: Mutex::new(s),
                pool,
            })
        })
    }

    /// Continues the run in `dir` from `checkpoint` (a file) or its newest valid checkpoint,
    /// as `capsflow resume` does; with `steps` or `duration` (t*), on to that end instead of
    /// the run's own (also after it finished), as `capsflow resume --steps/--duration`.
    #[staticmethod]
    #[pyo3(signature = (dir, checkpoint=None, threads=None, quiet=true, steps=None, duration=None))]
    #[allow(clippy::too_many_arguments)]
    fn resume(
        py: Python<'_>,
        dir: String,
        checkpoint: Option<String>,
        threads: Option<usize>,
        quiet: bool,
        steps: Option<u64>,
        duration: Option<f64>,
    ) -> PyResult<Self> {
        use capsflow::sim::driver::RunLength;
        let length = match (steps, duration) {
            (Some(_), Some(_)) => {
                return Err(PyValueError::new_err(
                    "give at most one of steps and duration",
                ))
            }
            (Some(n), None) => Some(RunLength::Steps(n)),
            (None, Some(t)) => Some(RunLength::Duration(t)),
            (None, None) => None,
        };
        detached(py, move || {
            let pool = pool(threads)?;
            let opts = RunOptions {
                quiet,
                ..Default::default()
            };
            let s = pool.install(|| {
                RunSession::resume(
                    Path::new(&dir),
                    checkpoint.as_deref().map(Path::new),
                    opts,
                    length,
                )
            })?;
            Ok(Self {
                inner: Mutex::new(s),
                pool,
            })
        })
    }

    /// Runs the next `n` steps. With `check_signals`, a Ctrl-C (SIGINT; KeyboardInterrupt in
    /// a notebook) during them stops the run after the current step with a checkpoint, as
    /// SIGINT stops `capsflow run`, and raises KeyboardInterrupt saying where the checkpoint
    /// is. Returns None, or {"step", "signal", "checkpoint"} when the run stopped early.
    #[pyo3(signature = (n, check_signals=true))]
    fn advance<'py>(
        &self,
        py: Python<'py>,
        n: u64,
        check_signals: bool,
    ) -> PyResult<Option<Bound<'py, PyDict>>> {
        let left = self.read(py, |s| Ok(s.total_steps().saturating_sub(s.step())))?;
        if n > left || !check_signals {
            // the error for too many steps, or a run without signal checks, in one call
            let out = self.with(py, move |s| s.advance(n))?;
            return match out {
                Some(o) => outcome_dict(py, &o),
                None => Ok(None),
            };
        }
        for _ in 0..n {
            if let Some(o) = self.with(py, |s| s.advance(1))? {
                return outcome_dict(py, &o);
            }
            if let Err(interrupt) = py.check_signals() {
                if !interrupt.is_instance_of::<PyKeyboardInterrupt>(py) {
                    return Err(interrupt);
                }
                if self.read(py, |s| Ok(s.is_finished()))? {
                    return Err(interrupt);
                }
                let o = self.with(py, |s| s.stop(Some(2)))?;
                let Outcome::Stopped {
                    step, checkpoint, ..
                } = &o
                else {
                    return Err(interrupt);
                };
                let dir = self.read(py, |s| Ok(s.dir().display().to_string()))?;
                return Err(PyKeyboardInterrupt::new_err(format!(
                    "interrupted after step {step}: checkpoint written to {}; continue with \
                     capsflow.Simulation.resume({dir:?}) or `capsflow resume {dir}`",
                    checkpoint.display()
                )));
            }
        }
        Ok(None)
    }

    /// Stops the run after the last step done with a checkpoint (as SIGINT would); returns
    /// {"step", "signal", "checkpoint"}.
    fn stop<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let o = self.with(py, |s| s.stop(None))?;
        outcome_dict(py, &o)
    }

    /// Writes a checkpoint of the current state: into the run's `checkpoints/` (None) or to
    /// the file `path`; returns its path.
    #[pyo3(signature = (path=None))]
    fn checkpoint(&self, py: Python<'_>, path: Option<String>) -> PyResult<String> {
        self.with(py, move |s| {
            Ok(s.checkpoint(path.as_deref().map(Path::new))?
                .display()
                .to_string())
        })
    }

    /// The last step done.
    #[getter]
    fn step(&self, py: Python<'_>) -> PyResult<u64> {
        self.read(py, |s| Ok(s.step()))
    }

    /// t/t* after the last step done.
    #[getter]
    fn time(&self, py: Python<'_>) -> PyResult<f64> {
        self.read(py, |s| Ok(s.time()))
    }

    /// Steps of the whole run.
    #[getter]
    fn total_steps(&self, py: Python<'_>) -> PyResult<u64> {
        self.read(py, |s| Ok(s.total_steps()))
    }

    /// Whether every step is done (summary.json and the fit written).
    #[getter]
    fn finished(&self, py: Python<'_>) -> PyResult<bool> {
        self.read(py, |s| Ok(s.is_finished()))
    }

    /// Whether the run was stopped early (with a checkpoint).
    #[getter]
    fn stopped(&self, py: Python<'_>) -> PyResult<bool> {
        self.read(py, |s| Ok(s.stopped().is_some()))
    }

    /// The progress message of the latest output step (⟨D⟩, μ_r).
    #[getter]
    fn message(&self, py: Python<'_>) -> PyResult<String> {
        self.read(py, |s| Ok(s.message().to_string()))
    }

    /// The run's output folder.
    #[getter]
    fn dir(&self, py: Python<'_>) -> PyResult<String> {
        self.read(py, |s| Ok(s.dir().display().to_string()))
    }

    /// Number of capsules.
    #[getter]
    fn capsule_count(&self, py: Python<'_>) -> PyResult<usize> {
        self.read(py, |s| Ok(s.system().capsules.len()))
    }

    /// The lattice size [Nx, Ny, Nz].
    #[getter]
    fn size(&self, py: Python<'_>) -> PyResult<[usize; 3]> {
        self.read(py, |s| Ok(s.system().fluid.size()))
    }

    /// The derived lattice values ([derived] of config.resolved.toml) as JSON.
    fn derived_json(&self, py: Python<'_>) -> PyResult<String> {
        self.read(py, |s| Ok(serde_json::to_string(s.derived())?))
    }

    /// The configuration as run ([input]) as TOML.
    fn config_toml(&self, py: Python<'_>) -> PyResult<String> {
        self.read(py, |s| Ok(toml::to_string(&s.loaded().table)?))
    }

    /// Node positions of capsule `c` (f64 bytes, 3 per node).
    fn nodes<'py>(&self, py: Python<'py>, c: usize) -> PyResult<Bound<'py, PyBytes>> {
        let v = self.read(py, |s| {
            let r = Self::capsule(s, c)?;
            Ok(s.system().capsules.positions()[r].to_vec())
        })?;
        Ok(f64_bytes(py, v.iter().flatten().copied()))
    }

    /// Node velocities of capsule `c` in the last step (f64 bytes, 3 per node).
    fn velocities<'py>(&self, py: Python<'py>, c: usize) -> PyResult<Bound<'py, PyBytes>> {
        let v = self.read(py, |s| {
            let r = Self::capsule(s, c)?;
            Ok(s.system()
                .velocities
                .get(r)
                .map(<[_]>::to_vec)
                .unwrap_or_default())
        })?;
        Ok(f64_bytes(py, v.iter().flatten().copied()))
    }

    /// Total node forces of capsule `c` in the last step, as spread (f64 bytes, 3 per node).
    fn forces<'py>(&self, py: Python<'py>, c: usize) -> PyResult<Bound<'py, PyBytes>> {
        let v = self.read(py, |s| {
            let r = Self::capsule(s, c)?;
            Ok(s.system()
                .forces
                .get(r)
                .map(<[_]>::to_vec)
                .unwrap_or_default())
        })?;
        Ok(f64_bytes(py, v.iter().flatten().copied()))
    }

    /// Triangles of capsule `c`, node indices local to it (u32 bytes, 3 per face).
    fn faces<'py>(&self, py: Python<'py>, c: usize) -> PyResult<Bound<'py, PyBytes>> {
        let v = self.read(py, |s| {
            Self::capsule(s, c)?;
            Ok(s.system().capsules.faces_of(c).to_vec())
        })?;
        let b: Vec<u8> = v.iter().flatten().flat_map(|i| i.to_le_bytes()).collect();
        Ok(PyBytes::new(py, &b))
    }

    /// The shape of capsule `c` (as `capsules.csv` reports it): D, theta, r1, r2, r3,
    /// centroid, volume, area.
    fn shape<'py>(&self, py: Python<'py>, c: usize) -> PyResult<Bound<'py, PyDict>> {
        let sh = self.read(py, |s| {
            let r = Self::capsule(s, c)?;
            let caps = &s.system().capsules;
            Ok(capsflow::membrane::shape::analyse(
                &caps.positions()[r],
                caps.faces_of(c),
            ))
        })?;
        let d = PyDict::new(py);
        d.set_item("D", sh.deformation)?;
        d.set_item("theta", sh.inclination)?;
        d.set_item("r1", sh.radii[0])?;
        d.set_item("r2", sh.radii[1])?;
        d.set_item("r3", sh.radii[2])?;
        d.set_item("centroid", sh.centroid)?;
        d.set_item("volume", sh.volume)?;
        d.set_item("area", sh.area)?;
        Ok(d)
    }

    /// The stresslets of capsule `c` about its centroid from the last step's forces, in
    /// lattice units, each as [xx, yy, zz, xy, xz, yz]: elastic, viscous, contact.
    fn stresslet<'py>(&self, py: Python<'py>, c: usize) -> PyResult<Bound<'py, PyDict>> {
        let st = self.read(py, |s| {
            let r = Self::capsule(s, c)?;
            let caps = &s.system().capsules;
            let sh = capsflow::membrane::shape::analyse(&caps.positions()[r], caps.faces_of(c));
            Ok(s.system().stresslets(c, sh.centroid))
        })?;
        let d = PyDict::new(py);
        d.set_item("elastic", st.elastic)?;
        d.set_item("viscous", st.viscous)?;
        d.set_item("contact", st.contact)?;
        Ok(d)
    }

    /// Density and velocity of every lattice node, x fastest (f64 bytes: Nx·Ny·Nz and
    /// 3·Nx·Ny·Nz values).
    fn fluid_fields<'py>(
        &self,
        py: Python<'py>,
    ) -> PyResult<(Bound<'py, PyBytes>, Bound<'py, PyBytes>)> {
        let (rho, u) = self.with(py, |s| Ok(s.system().fluid.fields()))?;
        Ok((
            f64_bytes(py, rho.into_iter()),
            f64_bytes(py, u.into_iter().flatten()),
        ))
    }
}

/// The Rust side of the `capsflow` Python package.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(cli_main, m)?)?;
    m.add_function(wrap_pyfunction!(run_fluid, m)?)?;
    m.add_function(wrap_pyfunction!(has_capsules, m)?)?;
    m.add_function(wrap_pyfunction!(sweep, m)?)?;
    m.add_function(wrap_pyfunction!(read_vtp, m)?)?;
    m.add_class::<Session>()?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
