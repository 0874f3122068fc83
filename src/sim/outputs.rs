//! What every run writes besides its own series: the folder's owned outputs, the resolved
//! configuration, the fluid's CSV rows and VTK snapshots, the configuration text and fluid
//! state of a checkpoint.

use super::{driver, plan, stability};
use crate::config::{Loaded, Precision};
use crate::io::checkpoint::Checkpoint;
use crate::io::csv::CsvWriter;
use crate::io::vtk::{self, Array};
use crate::parallel::is_root;
use crate::solver::FluidSolver;
use crate::units::Derived;
use anyhow::{Context, Result};
use std::path::Path;

/// What a run writes into its folder. A fresh run removes these first, so that nothing of an
/// earlier run into the same folder (its snapshots above all, which `render` would draw) is
/// mixed with the new run's outputs; anything else in the folder is left alone.
pub const OWNED_OUTPUTS: [&str; 13] = [
    "vtk",
    "checkpoints",
    "diagnostic",
    "capsules.csv",
    "suspension.csv",
    "fluid.csv",
    "fit.csv",
    "fit.png",
    "fit.svg",
    "summary.json",
    "membranes.pvd",
    "fluid.pvd",
    "config.resolved.toml",
];

/// Removes an earlier run's [`OWNED_OUTPUTS`] from `dir` (root rank only) and says so unless
/// `quiet`. Returns the names removed.
pub fn clear_previous_run(dir: &Path, quiet: bool) -> Result<Vec<&'static str>> {
    if !is_root() {
        return Ok(Vec::new());
    }
    let mut removed = Vec::new();
    for name in OWNED_OUTPUTS {
        let p = dir.join(name);
        let gone = if p.is_dir() {
            std::fs::remove_dir_all(&p)
        } else if p.exists() {
            std::fs::remove_file(&p)
        } else {
            continue;
        };
        gone.with_context(|| format!("removing the earlier run's {}", p.display()))?;
        removed.push(name);
    }
    if !removed.is_empty() && !quiet {
        eprintln!(
            "note: {} held an earlier run; removed its {} (use `resume` to continue a run instead)",
            dir.display(),
            removed.join(", ")
        );
    }
    Ok(removed)
}

/// Prints a fresh run's plan (unless quiet) and its warnings (on the root rank); with
/// `--strict` a plan with warnings is an error, before anything is written.
pub fn announce_plan(p: &plan::Plan, opts: &driver::RunOptions) -> Result<()> {
    if opts.strict && !p.warnings.is_empty() {
        anyhow::bail!(
            "--strict: {} (drop --strict to run it anyway)",
            p.warnings.join("; ")
        );
    }
    if is_root() {
        if !opts.quiet {
            p.lines.iter().for_each(|l| eprintln!("{l}"));
        }
        p.warnings.iter().for_each(|w| eprintln!("warning: {w}"));
    }
    Ok(())
}

/// Writes `config.resolved.toml`: every input (after overrides), the whole configuration with
/// every default filled in, and every derived value.
pub fn write_resolved(dir: &Path, l: &Loaded, d: &Derived) -> Result<()> {
    if !is_root() {
        return Ok(());
    }
    let mut doc = toml::Table::new();
    doc.insert("input".into(), toml::Value::Table(l.table.clone()));
    let effective = toml::Value::try_from(&l.config).context("serialising the configuration")?;
    doc.insert("effective".into(), effective);
    let derived = toml::Value::try_from(d).context("serialising derived values")?;
    doc.insert("derived".into(), derived);
    let provenance =
        toml::Value::try_from(crate::provenance::current()).context("serialising provenance")?;
    doc.insert("provenance".into(), provenance);
    let text = format!(
        "# Resolved configuration written by capsflow {}: [input] is the configuration as run (with\n\
         # --set overrides applied), [effective] the same with every default filled in, [derived]\n\
         # the lattice values computed from it (lattice units), [provenance] the build and the run\n\
         # (version, git commit, date, host, command line, threads, ranks).\n{}",
        env!("CARGO_PKG_VERSION"),
        toml::to_string_pretty(&doc)?
    );
    std::fs::write(dir.join("config.resolved.toml"), text)
        .context("writing config.resolved.toml")?;
    Ok(())
}

/// The fluid's outputs of a run: `fluid.csv` and the `fluid.pvd` series of `.vti` snapshots.
/// In a distributed run only rank 0 writes the CSV and the series (the others hold discarding
/// writers); every rank takes part in the scans and gathers, and writes its snapshot pieces.
pub struct FluidOutput {
    csv: CsvWriter,
    series: vtk::Series,
    vtk_dir: std::path::PathBuf,
    m0: f64,
}

impl FluidOutput {
    pub const COLUMNS: [&'static str; 6] = [
        "step",
        "time",
        "mass",
        "max_speed",
        "wall_stress_top",
        "wall_stress_bottom",
    ];

    /// Creates the files in `dir`; the initial mass of `fl` is the reference for the drift check.
    pub fn create(dir: &Path, d: &Derived, fl: &dyn FluidSolver) -> Result<Self> {
        let m0 = fl.mass();
        let vtk_dir = dir.join("vtk");
        if d.vtk_every_steps > 0 {
            std::fs::create_dir_all(&vtk_dir)?;
        }
        Ok(Self {
            csv: CsvWriter::create_on_root(&dir.join("fluid.csv"), &Self::COLUMNS)?,
            series: vtk::Series::new_on_root(dir.join("fluid.pvd")),
            vtk_dir,
            m0,
        })
    }

    /// Reopens the outputs of a run resumed after `step` (rows and snapshots after it are
    /// dropped); `m0` is the initial mass of the original run.
    pub fn resume(dir: &Path, m0: f64, step: u64) -> Result<Self> {
        let vtk_dir = dir.join("vtk");
        std::fs::create_dir_all(&vtk_dir)?;
        Ok(Self {
            csv: CsvWriter::resume_on_root(&dir.join("fluid.csv"), &Self::COLUMNS, step)
                .context("reopening fluid.csv")?,
            series: vtk::Series::resume_on_root(dir.join("fluid.pvd"), step)
                .context("reopening fluid.pvd")?,
            vtk_dir,
            m0,
        })
    }

    /// The reference mass of the drift check.
    pub fn mass0(&self) -> f64 {
        self.m0
    }

    /// Forces `fluid.csv` to disk.
    pub fn sync(&mut self) -> Result<()> {
        self.csv.sync().context("syncing fluid.csv")
    }

    /// Writes the row of `step`; returns the scan of the lattice it came from, for
    /// [`FluidOutput::check`].
    pub fn record(
        &mut self,
        fl: &dyn FluidSolver,
        d: &Derived,
        step: u64,
    ) -> Result<stability::FluidScan> {
        let scan = stability::scan_fluid(fl);
        let (top, bottom) = fl.wall_shear_stress();
        self.csv.row(&[
            step as f64,
            d.time_of(step),
            scan.mass,
            scan.max_speed,
            top,
            bottom,
        ])?;
        Ok(scan)
    }

    /// The fluid checks of [`stability::check_fluid`] on a recorded scan (mass drift against
    /// the run's initial mass).
    #[allow(clippy::result_large_err)]
    pub fn check(
        &self,
        scan: &stability::FluidScan,
        limits: &stability::Limits,
        at: stability::When,
    ) -> Result<(), stability::Instability> {
        stability::check_fluid(scan, self.m0, limits, at)
    }

    /// Writes a `.vti` snapshot and adds it to the series.
    pub fn snapshot(&mut self, fl: &dyn FluidSolver, d: &Derived, step: u64) -> Result<()> {
        let written = write_fluid_vti(fl, &self.vtk_dir.join(format!("fluid_{step:09}.vti")))?;
        let name = written.file_name().expect("a file").to_string_lossy();
        self.series.push(d.time_of(step), &format!("vtk/{name}"))?;
        Ok(())
    }
}

/// Is `step` an output step (every `every` steps, and the last one)?
pub fn is_output(step: u64, every: u64, last: u64) -> bool {
    step.is_multiple_of(every) || step == last
}

/// The configuration text a checkpoint stores: the run's `[input]` table as TOML with
/// `domain.collision` named (the default changed from BGK to TRT; checkpoints without it are
/// older and ran BGK, [`crate::sim::driver::collision_of_older_checkpoints`]), or after a
/// resume the checkpoint's own text unchanged.
pub fn config_text(l: &Loaded, ck: Option<&Checkpoint>) -> Result<String> {
    match ck {
        Some(ck) => Ok(ck.config.clone()),
        None => {
            let mut table = l.table.clone();
            if let Some(domain) = table.get_mut("domain").and_then(|d| d.as_table_mut()) {
                domain
                    .entry("collision")
                    .or_insert_with(|| l.config.domain.collision.name().into());
            }
            toml::to_string(&table).context("serialising the configuration")
        }
    }
}

/// A checkpoint of the fluid alone (capsule runs add positions and Maxwell states).
pub fn fluid_checkpoint(
    fl: &dyn FluidSolver,
    step: u64,
    mass0: f64,
    config: &str,
    base: &str,
) -> Checkpoint {
    Checkpoint {
        step,
        mass0,
        config: config.into(),
        base: base.into(),
        precision: fl.precision().into(),
        size: fl.size().map(|n| n as u64),
        populations: fl.export_populations(),
        positions: Vec::new(),
        maxwell: Vec::new(),
        slip: Vec::new(),
        hinges: Vec::new(),
        last_interpolated: Vec::new(),
    }
}

/// Density and velocity as a `.vti` at `path`; returns the file to reference. In a distributed
/// run (collective) every rank writes its piece `<stem>_r<rank>.vti` beside it and rank 0 the
/// `<stem>.pvti` master, which is returned.
pub fn write_fluid_vti(fl: &dyn FluidSolver, path: &Path) -> Result<std::path::PathBuf> {
    let Some(comm) = crate::parallel::world() else {
        let (rho, u) = fl.fields();
        let u: Vec<f32> = u.iter().flatten().map(|&v| v as f32).collect();
        vtk::write_vti(path, fl.size(), &fluid_arrays(&rho, &u))
            .with_context(|| format!("writing {}", path.display()))?;
        return Ok(path.to_path_buf());
    };
    let [nx, ny, nz] = fl.size();
    let ([y0, y1, z0, z1], rho, u) = fl.piece_fields();
    let u: Vec<f32> = u.iter().flatten().map(|&v| v as f32).collect();
    let stem = path.file_stem().expect("a file name").to_string_lossy();
    let piece_name = |r: usize| format!("{stem}_r{r}.vti");
    let piece = path.with_file_name(piece_name(comm.rank()));
    let extent = [0, nx - 1, y0, y1, z0, z1];
    let arrays = fluid_arrays(&rho, &u);
    let wrote = vtk::write_vti_piece(&piece, [nx, ny, nz], extent, &arrays)
        .with_context(|| format!("writing {}", piece.display()));
    let extents = comm.all_gather(&[y0 as f64, y1 as f64, z0 as f64, z1 as f64]);
    wrote?;
    let master = path.with_extension("pvti");
    if is_root() {
        let pieces: Vec<([usize; 6], String)> = extents
            .iter()
            .enumerate()
            .map(|(r, e)| {
                (
                    [
                        0,
                        nx - 1,
                        e[0] as usize,
                        e[1] as usize,
                        e[2] as usize,
                        e[3] as usize,
                    ],
                    piece_name(r),
                )
            })
            .collect();
        vtk::write_pvti(&master, [nx, ny, nz], &pieces, &arrays)
            .with_context(|| format!("writing {}", master.display()))?;
    }
    Ok(master)
}

fn fluid_arrays<'a>(rho: &'a [f64], u: &'a [f32]) -> [Array<'a>; 2] {
    [
        Array::F64 {
            name: "density",
            components: 1,
            data: rho,
        },
        Array::F32 {
            name: "velocity",
            components: 3,
            data: u,
        },
    ]
}

/// The storage precision chosen in a configuration.
pub fn precision_name(p: Precision) -> &'static str {
    match p {
        Precision::F64 => "f64",
        Precision::F32 => "f32",
    }
}
