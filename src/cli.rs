//! The `capsflow` command line: `run`, `resume`, `fit`, `bench`, `sweep`, `plot`, `render`.

use crate::sim::{Outcome, RunOptions};
use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use std::path::PathBuf;

#[derive(Parser, Debug)]
#[command(
    name = "capsflow",
    version,
    about = "Viscoelastic capsules in shear flow (IB-LBM)"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum Precision {
    F64,
    F32,
}

/// `--streaming` of `bench` (the configuration's `domain.streaming`).
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum StreamingArg {
    TwoLattice,
    Aa,
}

impl From<StreamingArg> for crate::fluid::Streaming {
    fn from(s: StreamingArg) -> Self {
        match s {
            StreamingArg::TwoLattice => Self::TwoLattice,
            StreamingArg::Aa => Self::Aa,
        }
    }
}

/// `--device`: where the fluid runs (the configuration's `domain.device`).
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum DeviceArg {
    Cpu,
    Gpu,
}

impl From<DeviceArg> for crate::config::Device {
    fn from(d: DeviceArg) -> Self {
        match d {
            DeviceArg::Cpu => Self::Cpu,
            DeviceArg::Gpu => Self::Gpu,
        }
    }
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run a simulation from a TOML configuration.
    Run {
        /// The configuration file.
        config: PathBuf,
        /// Output folder (created if missing).
        #[arg(long)]
        out: PathBuf,
        /// Worker threads (default: all cores). Results do not depend on it.
        #[arg(long)]
        threads: Option<usize>,
        /// Override a configuration field, e.g. --set capsule.capillary=0.2 (repeatable).
        #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
        set: Vec<String>,
        /// No progress output.
        #[arg(long)]
        quiet: bool,
        /// Refuse to start when the plan warns (an input outside the ranges where the method
        /// is known to work: τ near ½, t* under 20 steps, a mesh far from Δx, 10⁸ steps).
        #[arg(long)]
        strict: bool,
        /// Stop after this step with a checkpoint, as SIGTERM would (to split a run into jobs).
        #[arg(long, value_name = "STEP")]
        stop_at_step: Option<u64>,
        /// Where the fluid runs, as `domain.device` (gpu: a build with `--features gpu`).
        #[arg(long, value_enum)]
        device: Option<DeviceArg>,
    },
    /// Continue the run in DIR from its newest valid checkpoint (bitwise the same as if it had
    /// not been interrupted, with any thread count).
    Resume {
        /// The run's output folder.
        dir: PathBuf,
        /// Worker threads (default: all cores). Results do not depend on it.
        #[arg(long)]
        threads: Option<usize>,
        /// No progress output.
        #[arg(long)]
        quiet: bool,
        /// Stop again after this step with a checkpoint.
        #[arg(long, value_name = "STEP")]
        stop_at_step: Option<u64>,
        /// Go on to this last step instead of the run's own end (also after it finished).
        #[arg(long, value_name = "N", conflicts_with = "duration")]
        steps: Option<u64>,
        /// Go on to this time in t* instead of the run's own end (runs with capsules; also
        /// after it finished).
        #[arg(long, value_name = "T")]
        duration: Option<f64>,
        /// Run the fluid on this device from here on (a checkpoint resumes on either).
        #[arg(long, value_enum)]
        device: Option<DeviceArg>,
    },
    /// Fit D(t/t*) of a finished run: fit.csv, summary.json, fit.png/svg.
    Fit {
        /// The run's output folder.
        dir: PathBuf,
        /// Print the fit as one JSON object.
        #[arg(long)]
        json: bool,
        /// Fit only t/t* <= T (the fit-window check); writes nothing into DIR.
        #[arg(long, value_name = "T")]
        until: Option<f64>,
    },
    /// Run every point of a parameter sweep (a base configuration and lists of values) in its
    /// own folder of OUT, skipping finished points and resuming interrupted ones; then write
    /// OUT/summary.csv.
    Sweep {
        /// The sweep file: `base = "config.toml"`, `[grid]` lists, `[set]` values.
        file: PathBuf,
        /// Output folder: one run folder per point, summary.csv.
        #[arg(long)]
        out: PathBuf,
        /// Points run at once.
        #[arg(long, default_value_t = 1)]
        jobs: usize,
        /// Worker threads of each point (default: the cores divided by --jobs).
        #[arg(long)]
        threads: Option<usize>,
        /// Only errors on the terminal.
        #[arg(long)]
        quiet: bool,
        /// Where the points' fluid runs (`run --device` and `resume --device` of each point).
        #[arg(long, value_enum)]
        device: Option<DeviceArg>,
    },
    /// Draw the paper's figures (PNG and SVG) from DIR/summary.csv and the run folders of a sweep.
    Plot {
        /// The sweep's output folder.
        dir: PathBuf,
        /// Where the figures go (default DIR/figures).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Picture the membranes of a run at a snapshot: side views in the yz- and xz-planes (PNG).
    Render {
        /// The run's output folder (with vtk/membranes_STEP.vtp).
        dir: PathBuf,
        /// The snapshot's step (default: the newest).
        #[arg(long)]
        step: Option<u64>,
        /// The PNG file (default DIR/membranes_STEP.png).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Height of each view in pixels.
        #[arg(long, default_value_t = 600)]
        height: u32,
        /// Face colours: auto (by capsule in a suspension, uniform for one capsule), uniform,
        /// capsule, or a face field of the snapshot through a colour map with a colour bar
        /// (energy_density, area_ratio, I1, I2, elastic_tension, viscous_tension: tensions as
        /// the mean tension, half the trace).
        #[arg(long, default_value = "auto")]
        color: String,
        /// A frame per snapshot into DIR/frames (or --out FOLDER), over one common frame and
        /// colour range.
        #[arg(long)]
        all: bool,
        /// Also join the frames into a movie with ffmpeg (implies --all): FILE (.mp4, or .gif),
        /// default DIR/membranes.mp4.
        #[arg(long, num_args = 0..=1, default_missing_value = "DIR/membranes.mp4", value_name = "FILE")]
        movie: Option<PathBuf>,
        /// Frames per second of the movie.
        #[arg(long, default_value_t = 10)]
        fps: u32,
    },
    /// Time the complete fluid step against a memory-bandwidth roofline.
    Bench {
        /// Lattice size: N (a cube) or NX,NY,NZ.
        #[arg(long, default_value = "128", value_parser = parse_size)]
        size: [usize; 3],
        /// Storage precision of the populations; with --membrane, the arithmetic of the face
        /// kernel (`[capsule] force_precision`).
        #[arg(long, value_enum, default_value = "f64")]
        precision: Precision,
        /// Streaming pattern: the in-place AA pattern (the runs' default) or two lattices (pull).
        #[arg(long, value_enum, default_value = "aa")]
        streaming: StreamingArg,
        #[arg(long, default_value_t = 50)]
        steps: usize,
        /// Worker threads (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
        /// Time the membrane force pass and shape analysis of N capsules (2420 faces each)
        /// instead of the fluid step.
        #[arg(long, value_name = "N")]
        membrane: Option<usize>,
        /// Time the coupled step of this configuration (with capsules) against the bare fluid
        /// step of the same lattice, with a breakdown by phase.
        #[arg(long, value_name = "CONFIG.toml")]
        config: Option<PathBuf>,
        /// Overrides for --config, as for `run`.
        #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
        set: Vec<String>,
        /// Distributed fluid bench only: the blocks BX,BY,BZ (BX = 1), as `domain.blocks`
        /// (default: chosen automatically).
        #[arg(long, value_parser = parse_size)]
        blocks: Option<[usize; 3]>,
        /// The fluid bench on this device (gpu: against the device's copy-kernel roofline);
        /// with --config, where the fluid of the coupled step runs.
        #[arg(long, value_enum)]
        device: Option<DeviceArg>,
    },
}

fn parse_size(s: &str) -> Result<[usize; 3], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let nums: Result<Vec<usize>, _> = parts.iter().map(|p| p.parse::<usize>()).collect();
    let nums =
        nums.map_err(|_| format!("size must be N or NX,NY,NZ with positive integers, got `{s}`"))?;
    let size = match nums.as_slice() {
        [n] => [*n; 3],
        [a, b, c] => [*a, *b, *c],
        _ => return Err(format!("size must be N or NX,NY,NZ, got `{s}`")),
    };
    if size.contains(&0) {
        return Err(format!(
            "size must be positive in every direction, got `{s}`"
        ));
    }
    Ok(size)
}

/// After a run stopped early: says where its checkpoint is and how to continue; a signal ends
/// the process with the shell's status for it (128 + signal number).
fn report_stop(outcome: &Outcome, dir: &std::path::Path) {
    if !crate::parallel::is_root() {
        return;
    }
    if let Outcome::Stopped {
        step,
        signal,
        checkpoint,
    } = outcome
    {
        let why = match signal {
            Some(2) => "interrupted (SIGINT)".to_string(),
            Some(15) => "terminated (SIGTERM)".to_string(),
            Some(s) => format!("stopped by signal {s}"),
            None => "stopped as asked (--stop-at-step)".to_string(),
        };
        eprintln!(
            "{why} after step {step}: checkpoint written to {}; continue with `capsflow resume {}`",
            checkpoint.display(),
            dir.display()
        );
        if let Some(s) = signal {
            std::process::exit(128 + s);
        }
    }
}

fn init_threads(threads: Option<usize>) -> Result<()> {
    if let Some(n) = threads {
        anyhow::ensure!(n > 0, "--threads must be at least 1");
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .context("starting the thread pool")?;
    }
    Ok(())
}

/// The command line of this process (`std::env::args`).
pub fn main() -> Result<()> {
    main_from(std::env::args_os(), None)
}

/// The command line from an argument vector whose first item is the program name: what the
/// `capsflow` command of the Python package runs, where this process is the Python
/// interpreter. `exe` is the `capsflow` executable that `sweep` starts its points in (None:
/// this process's own, as for the binary). Help, version and usage errors print and exit as
/// for the binary.
pub fn main_from<I, T>(args: I, exe: Option<PathBuf>) -> Result<()>
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    let cli = Cli::parse_from(args);
    if let Some(c) = crate::parallel::world() {
        let distributed = matches!(
            cli.command,
            Command::Run { .. } | Command::Resume { .. } | Command::Bench { membrane: None, .. }
        );
        anyhow::ensure!(
            distributed,
            "started on {} ranks: only `run`, `resume` and `bench` (fluid or --config) run \
             distributed; start the other commands without mpirun",
            c.size()
        );
    }
    match cli.command {
        Command::Run {
            config,
            out,
            threads,
            set,
            quiet,
            strict,
            stop_at_step,
            device,
        } => {
            init_threads(threads)?;
            let mut set = set;
            if let Some(d) = device {
                set.push(device_override(d));
            }
            let loaded = crate::config::load(&config, &set)?;
            crate::sim::driver::install_signal_handlers()?;
            let opts = RunOptions {
                quiet,
                stop_at: stop_at_step,
                strict,
                device: None,
            };
            let outcome = if loaded.config.capsule.is_some() {
                let base = config.parent().map(PathBuf::from).unwrap_or_default();
                crate::sim::capsule_run::run_capsules_from(&loaded, &out, &base, None, &opts)?
            } else {
                crate::sim::run_fluid_from(&loaded, &out, None, &opts)?
            };
            report_stop(&outcome, &out);
        }
        Command::Resume {
            dir,
            threads,
            quiet,
            stop_at_step,
            steps,
            duration,
            device,
        } => {
            init_threads(threads)?;
            crate::sim::driver::install_signal_handlers()?;
            let opts = RunOptions {
                quiet,
                stop_at: stop_at_step,
                strict: false,
                device: device.map(Into::into),
            };
            use crate::sim::driver::RunLength;
            let length = match (steps, duration) {
                (Some(n), _) => Some(RunLength::Steps(n)),
                (None, Some(t)) => Some(RunLength::Duration(t)),
                (None, None) => None,
            };
            let outcome = crate::sim::driver::resume_to(&dir, &opts, length)?;
            report_stop(&outcome, &dir);
        }
        Command::Fit { dir, json, until } => {
            let fit = crate::analysis::summary::fit_run_until(&dir, until, json)?;
            if json {
                println!("{}", serde_json::to_string(&fit)?);
            }
        }
        Command::Sweep {
            file,
            out,
            jobs,
            threads,
            quiet,
            device,
        } => {
            let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
            let opts = crate::sweep::SweepOptions {
                exe: match exe {
                    Some(exe) => exe,
                    None => std::env::current_exe().context("finding the capsflow executable")?,
                },
                jobs,
                threads: threads.unwrap_or((cores / jobs.max(1)).max(1)),
                quiet,
                device: device.map(Into::into),
            };
            let report = crate::sweep::run_sweep(&file, &out, &opts)?;
            if let Some(s) = report.signal {
                eprintln!(
                    "sweep interrupted: rerun `capsflow sweep {} --out {}` to continue",
                    file.display(),
                    out.display()
                );
                std::process::exit(128 + s);
            }
            anyhow::ensure!(
                report.failed.is_empty(),
                "{} of {} points failed: {} (see sweep.log in their folders)",
                report.failed.len(),
                report.points,
                report.failed.join(", ")
            );
        }
        Command::Plot { dir, out } => {
            let out = out.unwrap_or_else(|| dir.join("figures"));
            let written = crate::analysis::figures::plot_sweep(&dir, &out)?;
            for f in &written {
                eprintln!("{}", f.describe());
            }
        }
        Command::Render {
            dir,
            step,
            out,
            height,
            color,
            all,
            movie,
            fps,
        } => {
            let options = crate::render::RenderOptions {
                height,
                colouring: (color != "auto").then(|| crate::render::Colouring::parse(&color)),
            };
            if all || movie.is_some() {
                anyhow::ensure!(
                    step.is_none(),
                    "--step picks one snapshot; --all and --movie draw every one"
                );
                let folder = out.unwrap_or_else(|| dir.join("frames"));
                let frames = crate::render::render_all(&dir, &folder, &options)?;
                eprintln!("wrote {} frames into {}", frames.len(), folder.display());
                if let Some(movie) = movie {
                    let movie = if movie.as_os_str() == "DIR/membranes.mp4" {
                        dir.join("membranes.mp4")
                    } else {
                        movie
                    };
                    crate::render::make_movie(&frames, &movie, fps)?;
                    eprintln!("wrote {}", movie.display());
                }
            } else {
                let path = crate::render::render_run(&dir, step, out.as_deref(), &options)?;
                eprintln!("wrote {}", path.display());
            }
        }
        Command::Bench {
            config: Some(cfg),
            set,
            steps,
            threads,
            json,
            device,
            ..
        } => {
            init_threads(threads)?;
            let mut set = set;
            if let Some(d) = device {
                set.push(device_override(d));
            }
            let loaded = crate::config::load(&cfg, &set)?;
            anyhow::ensure!(
                loaded.config.capsule.is_some(),
                "--config needs a configuration with [capsule]"
            );
            let base = cfg.parent().map(PathBuf::from).unwrap_or_default();
            let r = crate::bench::bench_coupled(&loaded, &cfg.display().to_string(), &base, steps)?;
            if !crate::parallel::is_root() {
                return Ok(());
            }
            print_report(&r, json)?;
        }
        Command::Bench {
            membrane: Some(n),
            precision,
            steps,
            threads,
            json,
            ..
        } => {
            init_threads(threads)?;
            // with --membrane, --precision is the arithmetic of the face kernel
            let fp = match precision {
                Precision::F64 => crate::membrane::ForcePrecision::F64,
                Precision::F32 => crate::membrane::ForcePrecision::F32,
            };
            let r = crate::membrane::bench::bench_membrane(n, 11, steps, fp)?;
            print_report(&r, json)?;
        }
        Command::Bench {
            size,
            precision,
            streaming,
            steps,
            threads,
            json,
            blocks,
            device,
            ..
        } => {
            init_threads(threads)?;
            if device == Some(DeviceArg::Gpu) {
                anyhow::ensure!(
                    crate::parallel::world().is_none(),
                    "bench --device gpu runs in one process; start it without mpirun"
                );
                return bench_gpu_fluid(size, precision, streaming.into(), steps, json);
            }
            if let Some(comm) = crate::parallel::world() {
                let r = match precision {
                    Precision::F64 => {
                        crate::bench::bench_fluid_distributed::<f64>(comm, size, steps, blocks)
                    }
                    Precision::F32 => {
                        crate::bench::bench_fluid_distributed::<f32>(comm, size, steps, blocks)
                    }
                }
                .map_err(anyhow::Error::msg)?;
                if !crate::parallel::is_root() {
                    return Ok(());
                }
                print_report(&r, json)?;
                return Ok(());
            }
            let bw = crate::bench::bandwidth_probe(5);
            let s = streaming.into();
            let r = match precision {
                Precision::F64 => crate::bench::bench_fluid::<f64>(size, steps, bw, s),
                Precision::F32 => crate::bench::bench_fluid::<f32>(size, steps, bw, s),
            };
            print_report(&r, json)?;
        }
    }
    Ok(())
}

/// `--set` of a `--device` choice.
fn device_override(d: DeviceArg) -> String {
    format!(
        "domain.device=\"{}\"",
        crate::config::Device::from(d).name()
    )
}

/// `bench --device gpu` of the fluid step.
#[cfg(feature = "gpu")]
fn bench_gpu_fluid(
    size: [usize; 3],
    precision: Precision,
    streaming: crate::fluid::Streaming,
    steps: usize,
    json: bool,
) -> Result<()> {
    let r = match precision {
        Precision::F64 => crate::bench::bench_fluid_gpu::<f64>(size, steps, streaming),
        Precision::F32 => crate::bench::bench_fluid_gpu::<f32>(size, steps, streaming),
    }
    .map_err(anyhow::Error::msg)?;
    print_report(&r, json)
}

#[cfg(not(feature = "gpu"))]
fn bench_gpu_fluid(
    _: [usize; 3],
    _: Precision,
    _: crate::fluid::Streaming,
    _: usize,
    _: bool,
) -> Result<()> {
    anyhow::bail!(
        "--device gpu needs capsflow built with its GPU backend: cargo build --release \
         --features gpu (and an OpenCL driver)"
    )
}

/// Prints a benchmark report: one JSON line, or its text ([`std::fmt::Display`]).
fn print_report<R: serde::Serialize + std::fmt::Display>(r: &R, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(r)?);
    } else {
        println!("{r}");
    }
    Ok(())
}
