//! A run with capsules: builds them from `[capsule]`, advances the coupled step, writes
//! `capsules.csv`, membrane and fluid VTK series, `summary.json`, and at the end the transient
//! fit (`fit.csv`, the D(t) plot), docs/design.md §5 and §7.

use crate::config::{BoundaryZ, Law, Loaded, MeshSpec};
use crate::io::checkpoint::Checkpoint;
use crate::io::csv::CsvWriter;
use crate::io::vtk::{self, Array};
use crate::membrane::shape::Shape;
use crate::membrane::{mesh_io, Capsules, LawKind, MembraneParams, Mesh};
use crate::parallel::is_root;
use crate::sim::coupled::{Coupled, Stresslets};
use crate::sim::driver::{self, Outcome, RunOptions};
use crate::sim::stability::{self, When};
use crate::sim::suspension::{self, SUSPENSION_COLUMNS};
use crate::sim::{config_text, fluid_checkpoint, write_resolved, FluidOutput};
use crate::units::Derived;
use anyhow::{bail, Context, Result};
use std::path::Path;

/// Columns of `capsules.csv`.
pub const CAPSULE_COLUMNS: [&str; 18] = [
    "step",
    "time",
    "capsule",
    "D",
    "theta",
    "r1",
    "r2",
    "r3",
    "cx",
    "cy",
    "cz",
    "volume_error",
    "area_error",
    "sxz_elastic",
    "sxz_viscous",
    "energy",
    "max_speed",
    "sxz_contact",
];

/// The capsule mesh of a configuration, centred at the origin, with equivalent radius R.
pub fn template_mesh(l: &Loaded, base: &Path) -> Result<Mesh> {
    let cap = l.config.capsule.as_ref().context("no [capsule] section")?;
    let mesh = match &cap.mesh {
        MeshSpec::Icosphere(n) => Mesh::icosphere(*n, cap.radius, [0.0; 3])?,
        MeshSpec::File(p) => {
            let path = if Path::new(p).is_absolute() {
                p.into()
            } else {
                base.join(p)
            };
            mesh_io::read_mesh_scaled(&path, cap.radius, [0.0; 3])
                .with_context(|| format!("capsule.mesh = {p:?}"))?
        }
    };
    Ok(mesh)
}

/// Membrane parameters in lattice units (from [`Derived`]).
pub fn membrane_params(l: &Loaded, d: &Derived) -> Result<MembraneParams> {
    let cap = l.config.capsule.as_ref().context("no [capsule] section")?;
    let cd = d.capsule.as_ref().context("no derived capsule values")?;
    let law = match cap.law {
        Law::Skalak => LawKind::Skalak,
        Law::NeoHookean => LawKind::NeoHookean,
    };
    Ok(MembraneParams {
        law,
        k_s: cd.k_s,
        k_alpha: cd.k_alpha,
        mu_m: cd.mu_m,
        e_m: Some(cd.e_m),
        k_v: cd.k_v,
        k_area: 0.0,
        kappa: cd.kappa,
        hinge_viscosity: cap.hinge_viscosity,
        force_precision: cap.force_precision,
    })
}

/// Builds the coupled system of a configuration, checking the placement.
pub fn build(l: &Loaded, d: &Derived, base: &Path) -> Result<Coupled> {
    let c = &l.config;
    let cap = c.capsule.as_ref().context("no [capsule] section")?;
    let mesh = template_mesh(l, base)?;
    let mut capsules = Capsules::new(membrane_params(l, d)?)?;
    let [nx, ny, nz] = c.domain.size.map(|n| n as f64);
    let reach = c.ibm.kernel.reach();
    let centres = suspension::centres(l, &mesh, reach)?;
    let t = capsules.add_template(mesh)?;
    let (key, gap) = match &c.suspension {
        Some(s) => ("suspension", s.gap),
        None => ("capsule.centres", 1.0),
    };
    for (k, ctr) in centres.iter().enumerate() {
        let idx = capsules.add_capsule(t, *ctr)?;
        if c.domain.boundary_z == BoundaryZ::Walls {
            let zs = capsules.positions()[capsules.node_range(idx)]
                .iter()
                .map(|p| p[2]);
            let (lo, hi) = zs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), z| {
                (a.min(z), b.max(z))
            });
            let (min_z, max_z) = (reach + 0.5, nz - 1.5 - reach);
            if lo <= min_z || hi >= max_z {
                bail!(
                    "config key `{key}` ({}): capsule {k} at {ctr:?} spans z = {lo:.2}..{hi:.2}; its membrane must stay \
                     farther than the kernel reach + 1 from the walls, z in ({min_z}, {max_z})",
                    l.source.locate(key)
                );
            }
        }
    }
    // Minimum-image distances (periodic in x and y), with a round-off allowance so that a
    // lattice packing exactly 2R + 1 apart is accepted.
    let region = crate::placement::Region {
        size: [nx, ny, nz],
        radius: cap.radius,
        gap,
        z_range: (c.domain.boundary_z == BoundaryZ::Walls).then_some((0.0, nz)),
    };
    for a in 0..centres.len() {
        for b in a + 1..centres.len() {
            let d = region.distance(&centres[a], &centres[b]);
            if d < 2.0 * cap.radius + gap - 1e-9 {
                bail!(
                    "config key `{key}` ({}): capsules {a} and {b} are {d:.2} apart, less than 2R + gap = {:.2}",
                    l.source.locate(key),
                    2.0 * cap.radius + gap
                );
            }
        }
    }
    let world = crate::parallel::world();
    let mut shape = None;
    if let Some(comm) = &world {
        // Each block must hold the rows and planes a stencil reaches beyond its first one:
        // the automatic split chooses among those, a requested one is checked.
        let reach = c.ibm.kernel.width() - 1;
        let blocks =
            crate::parallel::Blocks::new(c.domain.size, comm.size(), c.domain.blocks, reach)
                .map_err(|e| {
                    anyhow::anyhow!(
                        "{e} (the {:?} kernel reaches {reach} rows and planes)",
                        c.ibm.kernel
                    )
                })?;
        shape = Some(blocks.shape());
    }
    let fluid = crate::sim::build_fluid_in(l, d, world, shape)?;
    let periodic_z = c.domain.boundary_z == BoundaryZ::Periodic;
    let mut sys = Coupled::new(fluid, capsules, c.ibm.kernel, periodic_z);
    sys.viscous_move = c.ibm.viscous_move();
    sys.volume_constraint = c.ibm.volume_constraint;
    sys.fused_spreading = c.ibm.fused_spreading;
    sys.contact = crate::contact::ContactParams {
        range: c.contact.range,
        strength: c.contact.strength * sys.capsules.params().k_s,
    };
    Ok(sys)
}

/// One output row per capsule (stresslets in lattice units).
fn write_capsule_rows(
    sys: &Coupled,
    d: &Derived,
    step: u64,
    shapes: &[Shape],
    stresslets: &[Stresslets],
    csv: &mut CsvWriter,
) -> Result<()> {
    let stats = sys.capsules.stats();
    for (c, (sh, st)) in shapes.iter().zip(stresslets).enumerate() {
        let tpl = sys.capsules.template(sys.capsules.template_of(c));
        let v0 = tpl.reference.volume0;
        let a0 = tpl.reference.area0;
        let r = sys.capsules.node_range(c);
        let vmax = sys.velocities[r]
            .iter()
            .map(|u| (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt())
            .fold(0.0, f64::max);
        let energy = stats.get(c).copied().unwrap_or_default().total_energy();
        csv.row(&[
            step as f64,
            d.time_of(step),
            c as f64,
            sh.deformation,
            sh.inclination,
            sh.radii[0],
            sh.radii[1],
            sh.radii[2],
            sh.centroid[0],
            sh.centroid[1],
            sh.centroid[2],
            sh.volume / v0 - 1.0,
            sh.area / a0 - 1.0,
            st.elastic[4],
            st.viscous[4],
            energy,
            vmax,
            st.contact[4],
        ])?;
    }
    Ok(())
}

/// The capsules held as one `.vtp` (all of them, or a rank's piece of a distributed snapshot):
/// node force and velocity, capsule id; per-face strain invariants, energy density and
/// stresses. With `master` = (path, pieces), also the `.pvtp` that lists the pieces.
fn write_membrane_vtp(
    sys: &Coupled,
    path: &Path,
    master: Option<(&Path, &[String])>,
) -> Result<()> {
    let caps = &sys.capsules;
    let mut tris = Vec::with_capacity(caps.num_faces());
    let mut i1 = Vec::new();
    let mut i2 = Vec::new();
    let mut jac = Vec::new();
    let mut w = Vec::new();
    let mut te = Vec::new();
    let mut tv = Vec::new();
    let mut cid = Vec::with_capacity(caps.num_nodes());
    for (c, id) in sys.held().into_iter().enumerate() {
        let off = caps.node_range(c).start as u32;
        for f in caps.faces_of(c) {
            tris.push([f[0] + off, f[1] + off, f[2] + off]);
        }
        for ff in caps.face_fields(c) {
            i1.push(ff.i1);
            i2.push(ff.i2);
            jac.push(ff.j);
            w.push(ff.w);
            te.extend(tension_matrix(&ff.elastic_tension));
            tv.extend(tension_matrix(&ff.viscous_tension));
        }
        cid.extend(std::iter::repeat_n(id as i64, caps.node_range(c).len()));
    }
    let force: Vec<f64> = sys.forces.iter().flatten().copied().collect();
    let vel: Vec<f64> = sys.velocities.iter().flatten().copied().collect();
    let point_data = [
        Array::F64 {
            name: "force",
            components: 3,
            data: &force,
        },
        Array::F64 {
            name: "velocity",
            components: 3,
            data: &vel,
        },
        Array::I64 {
            name: "capsule",
            components: 1,
            data: &cid,
        },
    ];
    let cell_data = [
        Array::F64 {
            name: "I1",
            components: 1,
            data: &i1,
        },
        Array::F64 {
            name: "I2",
            components: 1,
            data: &i2,
        },
        Array::F64 {
            name: "area_ratio",
            components: 1,
            data: &jac,
        },
        Array::F64 {
            name: "energy_density",
            components: 1,
            data: &w,
        },
        Array::F64 {
            name: "elastic_tension",
            components: 9,
            data: &te,
        },
        Array::F64 {
            name: "viscous_tension",
            components: 9,
            data: &tv,
        },
    ];
    if let Some((m, pieces)) = master {
        vtk::write_pvtp(m, pieces, &point_data, &cell_data)
            .with_context(|| format!("writing {}", m.display()))?;
    }
    vtk::write_vtp(path, caps.positions(), &tris, &point_data, &cell_data)
        .with_context(|| format!("writing {}", path.display()))
}

/// [xx, yy, zz, xy, xz, yz] as a row-major 3×3 tensor (ParaView's 9-component layout).
fn tension_matrix(t: &[f64; 6]) -> [f64; 9] {
    [t[0], t[3], t[4], t[3], t[1], t[5], t[4], t[5], t[2]]
}

/// Runs a configuration with capsules into `dir`.
pub fn run_capsules(l: &Loaded, dir: &Path, base: &Path, quiet: bool) -> Result<()> {
    let opts = RunOptions {
        quiet,
        ..Default::default()
    };
    run_capsules_from(l, dir, base, None, &opts).map(|_| ())
}

/// A run with capsules from step 0 (`ck` = None) or continued after a checkpoint; at the end
/// (not when stopped early) `summary.json` and the fit.
pub fn run_capsules_from(
    l: &Loaded,
    dir: &Path,
    base: &Path,
    ck: Option<Checkpoint>,
    opts: &RunOptions,
) -> Result<Outcome> {
    let (mut run, first) = start_capsules(l, dir, base, ck, opts)?;
    let d = run.d.clone();
    let t0 = std::time::Instant::now();
    let outcome = driver::drive(&mut run, &d, dir, first, opts)?;
    if outcome == Outcome::Finished {
        finish_capsules(l, dir, &run, t0.elapsed().as_secs_f64(), opts.quiet)?;
    }
    Ok(outcome)
}

/// Everything [`run_capsules_from`] does before its loop: builds the system, and either
/// prepares a fresh run's outputs or restores the checkpoint and reopens the outputs; returns
/// the stepper and the first step to run. Also the start of [`crate::sim::session::Session`].
pub(crate) fn start_capsules(
    l: &Loaded,
    dir: &Path,
    base: &Path,
    ck: Option<Checkpoint>,
    opts: &RunOptions,
) -> Result<(CapsuleRun, u64)> {
    let d = Derived::from_config(&l.config);
    crate::units::check_step_counts(&l.config, &d).map_err(anyhow::Error::msg)?;
    let config = config_text(l, ck.as_ref())?;
    let mut sys = build(l, &d, base)?;
    let (fluid_out, caps_csv, susp_csv, membrane_series, first) = match &ck {
        None => {
            let tpl = sys.capsules.template(0);
            let edge = crate::sim::plan::mean_edge(&tpl.mesh.vertices, &tpl.mesh.faces);
            let p = crate::sim::plan::plan(&d, l.config.domain.tau, Some(edge));
            crate::sim::announce_plan(&p, opts)?;
            if is_root() {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("creating output folder {}", dir.display()))?;
                warn_maxwell(&d);
            }
            crate::sim::clear_previous_run(dir, opts.quiet)?;
            write_resolved(dir, l, &d)?;
            (
                FluidOutput::create(dir, &d, &*sys.fluid)?,
                CsvWriter::create_on_root(&dir.join("capsules.csv"), &CAPSULE_COLUMNS)?,
                CsvWriter::create_on_root(&dir.join("suspension.csv"), &SUSPENSION_COLUMNS)?,
                vtk::Series::new_on_root(dir.join("membranes.pvd")),
                0,
            )
        }
        Some(ck) => {
            driver::restore_fluid(&mut *sys.fluid, ck)?;
            if ck.positions.len() != sys.capsules.num_nodes() {
                bail!(
                    "checkpoint holds {} membrane nodes, the configuration {}",
                    ck.positions.len(),
                    sys.capsules.num_nodes()
                );
            }
            if ck.positions.iter().flatten().any(|v| !v.is_finite()) {
                bail!("checkpoint holds non-finite membrane node positions");
            }
            if ck.slip.iter().flatten().any(|v| !v.is_finite()) {
                bail!("checkpoint holds a non-finite slip of the semi-implicit move");
            }
            sys.capsules.positions_mut().copy_from_slice(&ck.positions);
            sys.capsules
                .import_viscous_state(&ck.maxwell)
                .context("checkpoint: Maxwell states")?;
            sys.capsules
                .set_slip(&ck.slip)
                .context("checkpoint: slip of the semi-implicit move")?;
            sys.capsules
                .set_last_interpolated(&ck.last_interpolated)
                .context("checkpoint: interpolated velocities of the last move")?;
            sys.capsules
                .import_hinge_state(&ck.hinges)
                .context("checkpoint: hinge states of the bending viscosity")?;
            (
                FluidOutput::resume(dir, ck.mass0, ck.step)?,
                CsvWriter::resume_on_root(&dir.join("capsules.csv"), &CAPSULE_COLUMNS, ck.step)
                    .context("reopening capsules.csv")?,
                CsvWriter::resume_on_root(
                    &dir.join("suspension.csv"),
                    &SUSPENSION_COLUMNS,
                    ck.step,
                )
                .context("reopening suspension.csv")?,
                vtk::Series::resume_on_root(dir.join("membranes.pvd"), ck.step)
                    .context("reopening membranes.pvd")?,
                ck.step + 1,
            )
        }
    };
    let run = CapsuleRun {
        sys,
        d,
        limits: l.config.stability,
        fluid_out,
        caps_csv,
        susp_csv,
        membrane_series,
        vtk_dir: dir.join("vtk"),
        config,
        base: match &ck {
            Some(ck) => ck.base.clone(),
            None => std::path::absolute(base)
                .unwrap_or_else(|_| base.into())
                .display()
                .to_string(),
        },
    };
    Ok((run, first))
}

/// What a finished run with capsules writes at its end (on rank 0): `summary.json` (with the
/// run's wall time `wall` in seconds) and the fit.
pub(crate) fn finish_capsules(
    l: &Loaded,
    dir: &Path,
    run: &CapsuleRun,
    wall: f64,
    quiet: bool,
) -> Result<()> {
    if is_root() {
        write_summary(
            l,
            &run.d,
            dir,
            run.sys.capsules.len(),
            run.sys.capsules.template(0).reference.volume0,
            wall,
        )?;
        fit_run(dir, quiet)?;
    }
    Ok(())
}

/// The [`driver::Stepper`] of a run with capsules: the coupled system and its outputs.
pub(crate) struct CapsuleRun {
    pub(crate) sys: Coupled,
    pub(crate) d: Derived,
    limits: stability::Limits,
    fluid_out: FluidOutput,
    caps_csv: CsvWriter,
    susp_csv: CsvWriter,
    membrane_series: vtk::Series,
    vtk_dir: std::path::PathBuf,
    config: String,
    base: String,
}

impl driver::Stepper for CapsuleRun {
    fn initial(&mut self) -> Result<()> {
        // Forces and stats of the initial state for the first rows (the shape is at rest,
        // so this Maxwell step changes nothing: S_M = 0, ΔC = 0).
        self.sys.capsules.compute_forces(1.0);
        Ok(())
    }
    fn step(&mut self, step: u64) -> Result<()> {
        Ok(self.sys.checked_step(When::of(&self.d, step))?)
    }
    fn output(&mut self, step: u64) -> Result<String> {
        // Outputs and checks read every capsule (gathered on every rank of a distributed run).
        self.sys.replicate();
        let scan = self.fluid_out.record(&*self.sys.fluid, &self.d, step)?;
        let shapes = self.sys.capsules.shapes();
        let stresslets: Vec<Stresslets> = shapes
            .iter()
            .enumerate()
            .map(|(c, sh)| self.sys.stresslets(c, sh.centroid))
            .collect();
        write_capsule_rows(
            &self.sys,
            &self.d,
            step,
            &shapes,
            &stresslets,
            &mut self.caps_csv,
        )?;
        let row = suspension::row(&self.sys, &self.d, step, &shapes, &stresslets);
        self.susp_csv.row(&row)?;
        let (mean_d, mu_r) = (row[2], row[10]);
        let at = When::of(&self.d, step);
        self.fluid_out.check(&scan, &self.limits, at)?;
        stability::check_capsules(&self.sys, &self.limits, at)?;
        Ok(format!("<D> {mean_d:.4} mu_r {mu_r:.4}"))
    }
    fn snapshot(&mut self, step: u64) -> Result<()> {
        let name = match crate::parallel::world().filter(|_| self.sys.is_distributed()) {
            // Each rank writes its own capsules, rank 0 also the master listing the pieces.
            Some(comm) => {
                self.sys.own();
                let stem = format!("membranes_{step:09}");
                let piece = |r: usize| format!("{stem}_r{r}.vtp");
                let pieces: Vec<String> = (0..comm.size()).map(piece).collect();
                let master = self.vtk_dir.join(format!("{stem}.pvtp"));
                write_membrane_vtp(
                    &self.sys,
                    &self.vtk_dir.join(piece(comm.rank())),
                    is_root().then_some((master.as_path(), pieces.as_slice())),
                )?;
                format!("{stem}.pvtp")
            }
            None => {
                let name = format!("membranes_{step:09}.vtp");
                write_membrane_vtp(&self.sys, &self.vtk_dir.join(&name), None)?;
                name
            }
        };
        self.membrane_series
            .push(self.d.time_of(step), &format!("vtk/{name}"))?;
        self.fluid_out.snapshot(&*self.sys.fluid, &self.d, step)
    }
    fn diagnostic(&mut self, dir: &Path) -> Result<Vec<std::path::PathBuf>> {
        let fluid = crate::sim::write_fluid_vti(&*self.sys.fluid, &dir.join("fluid.vti"))?;
        let membranes = dir.join("membranes.vtp");
        self.sys.replicate();
        if is_root() {
            write_membrane_vtp(&self.sys, &membranes, None)?;
        }
        Ok(vec![fluid, membranes])
    }
    fn diagnosis(&self) -> Option<String> {
        // the capsules were gathered by `diagnostic`
        crate::sim::stability::face_mode_diagnosis(&self.sys)
    }
    fn sync_outputs(&mut self) -> Result<()> {
        self.fluid_out.sync()?;
        self.caps_csv.sync().context("syncing capsules.csv")?;
        self.susp_csv.sync().context("syncing suspension.csv")
    }
    fn checkpoint(&mut self, step: u64) -> Checkpoint {
        self.sys.replicate();
        let mut ck = fluid_checkpoint(
            &*self.sys.fluid,
            step,
            self.fluid_out.mass0(),
            &self.config,
            &self.base,
        );
        ck.positions = self.sys.capsules.positions().to_vec();
        ck.maxwell = self.sys.capsules.export_viscous_state();
        ck.slip = self.sys.capsules.slip().to_vec();
        ck.hinges = self.sys.capsules.export_hinge_state();
        ck.last_interpolated = self.sys.capsules.last_interpolated().to_vec();
        ck
    }
    fn cells(&self) -> usize {
        self.sys.fluid.cells()
    }
}

/// Warns when the Maxwell branch cannot be both stable and a converged dashpot here.
fn warn_maxwell(d: &Derived) {
    if let Some(cd) = &d.capsule {
        if cd.mu_m > 0.0 && cd.t_m_shear > 0.1 {
            eprintln!(
                "warning: membrane viscosity: t_M·γ̇ = {:.2} (E_M/k_S = {:.1}); the standard linear solid is a converged \
                 dashpot only for t_M·γ̇ ≲ 0.1, and a stiffer E_M than {:.2e} ({} μ{}) risks instability here. Lower the \
                 Reynolds number or raise R (both lower k_S in lattice units) to simulate this Bq accurately.",
                cd.t_m_shear,
                cd.maxwell_modulus,
                cd.maxwell_cap * d.dynamic_viscosity,
                cd.maxwell_cap,
                if cd.maxwell_cap < crate::units::MAXWELL_STABILITY_CAP {
                    ", the cap for capsules that touch"
                } else {
                    ""
                }
            );
        }
        if cd.e_m > 2.0 * cd.maxwell_cap * d.dynamic_viscosity && cd.mu_m > 0.0 {
            eprintln!(
                "warning: E_M = {:.2e} exceeds twice the stability cap {} μ = {:.2e}; the run may blow up",
                cd.e_m,
                cd.maxwell_cap,
                cd.maxwell_cap * d.dynamic_viscosity
            );
        }
    }
}

pub use crate::analysis::series::{read_capsules_csv, CapsuleSeries};
pub use crate::analysis::summary::fit_run;
use crate::analysis::summary::write_summary;
