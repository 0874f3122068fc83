//! The run configuration: a TOML file with documented sections, overridable from the command
//! line (`--set section.key=value`). Unknown keys, wrong types and out-of-range values are
//! errors that name the key and its line (docs/design.md §7).
//!
//! ```toml
//! [domain]
//! size = [64, 64, 64]     # lattice nodes Nx, Ny, Nz; walls bound z
//! tau = 1.0               # relaxation time, > 1/2 (ν = (τ − ½)/3)
//! collision = "trt"       # "trt" (two relaxation times, the default) or "bgk"
//! # trt_magic = 0.25      # TRT only: Λ = (τ − ½)(τ⁻ − ½); ¼ at τ = 1 is BGK at τ = 1
//! boundary_z = "walls"    # "walls" (moving half-way bounce-back) or "periodic"
//! precision = "f64"       # population storage: "f64" or "f32" (shifted)
//! streaming = "aa"       # "aa" (in place, one lattice, the default) or "two-lattice"; same results
//!
//! [flow]
//! reynolds = 0.01         # Re = γ̇R²/ν (needs [capsule] radius), or give shear_rate instead
//! # shear_rate = 1e-4     # γ̇ in 1/steps
//! initial = "couette"     # "couette" (fully developed) or "rest"
//! body_force = [0, 0, 0]  # uniform force density (e.g. a pressure gradient)
//! allow_high_mach = false # accept a wall Mach number ≥ 0.1
//!
//! [run]
//! steps = 1000            # or duration = 20.0 (in t*, needs [capsule]); exactly one
//! output_every = 100      # same unit as steps/duration
//! vtk_every = 500         # same unit; 0 = no snapshots
//! checkpoint_every = 500  # same unit; 0 = no checkpoints on schedule
//! ```

use serde::{Deserialize, Serialize};
use std::path::Path;

/// A configuration error, already phrased for the user.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct ConfigError(pub String);

fn default_tau() -> f64 {
    1.0
}
fn default_one() -> f64 {
    1.0
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BoundaryZ {
    Walls,
    Periodic,
}

/// Storage precision of the populations (defined with the storage, [`crate::fluid::storage`]).
pub use crate::fluid::storage::Precision;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Initial {
    #[default]
    Couette,
    Rest,
}

/// `[domain]`: the lattice.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Domain {
    /// Lattice nodes [Nx, Ny, Nz]; the wall gap is H = Nz.
    pub size: [usize; 3],
    /// Relaxation time τ (ν = (τ − ½)/3).
    #[serde(default = "default_tau")]
    pub tau: f64,
    /// The collision ([`Collision`]): `"trt"` (the default; at τ = 1 bitwise the paper's BGK)
    /// or `"bgk"`.
    #[serde(default)]
    pub collision: Collision,
    /// TRT only: the magic parameter Λ = (τ − ½)(τ⁻ − ½) > 0 (default ¼, which at τ = 1 is
    /// BGK at τ = 1). Steady TRT flows depend on τ only through ν at a fixed Λ.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trt_magic: Option<f64>,
    #[serde(default = "default_boundary")]
    pub boundary_z: BoundaryZ,
    #[serde(default = "default_precision")]
    pub precision: Precision,
    /// Streaming pattern ([`crate::fluid::Streaming`]): `"aa"` (in place, half the memory and
    /// faster: the default) or `"two-lattice"`; bitwise the same results, and checkpoints
    /// resume in either.
    #[serde(default = "default_streaming")]
    pub streaming: crate::fluid::Streaming,
    /// Where the fluid runs ([`Device`]): `"cpu"` (the default) or `"gpu"`.
    #[serde(default)]
    pub device: Device,
    /// Distributed runs only: how many blocks the lattice is cut into along x, y and z,
    /// [1, b_y, b_z] with b_y · b_z the number of ranks (x is never split,
    /// [`crate::parallel::Blocks`]). Default: the split with the fewest halo cells.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub blocks: Option<[usize; 3]>,
}
/// The lattice-Boltzmann collision ([`crate::lattice::Rates`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Collision {
    /// One relaxation time τ for every moment (the paper's). Its steady flows, and the
    /// hydrodynamic size of an immersed boundary, move with τ (docs/design.md §2).
    Bgk,
    /// Two relaxation times: τ for the even moments (the viscosity) and τ⁻ = ½ + Λ/(τ − ½)
    /// for the odd ones, at the fixed magic parameter Λ (`domain.trt_magic`, default ¼).
    /// The default: at τ = 1 it is BGK at τ = 1 bit for bit, and at other τ it keeps the
    /// steady flows of τ = 1 where BGK does not.
    #[default]
    Trt,
}

/// The default TRT magic parameter: ¼, where TRT at τ = 1 is BGK at τ = 1 (τ⁻ = τ), the
/// paper's setting; at other τ it keeps the steady flows of τ = 1.
pub const DEFAULT_TRT_MAGIC: f64 = 0.25;

impl Collision {
    /// The name used in configurations (`"bgk"`, `"trt"`).
    pub fn name(self) -> &'static str {
        match self {
            Collision::Bgk => "bgk",
            Collision::Trt => "trt",
        }
    }
}

impl Domain {
    /// The collision's relaxation rates of this domain.
    pub fn rates(&self) -> crate::lattice::Rates {
        match self.collision {
            Collision::Bgk => crate::lattice::Rates::bgk(self.tau),
            Collision::Trt => {
                crate::lattice::Rates::trt(self.tau, self.trt_magic.unwrap_or(DEFAULT_TRT_MAGIC))
            }
        }
    }
}

/// Where the fluid step runs: on the CPU's cores, or on an OpenCL device (the GPU backend, a
/// build with `--features gpu`; serial runs only). The results are the same to round-off, and
/// checkpoints resume on either.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Device {
    #[default]
    Cpu,
    Gpu,
}

impl Device {
    /// The name used in configurations and reports (`"cpu"`, `"gpu"`).
    pub fn name(self) -> &'static str {
        match self {
            Device::Cpu => "cpu",
            Device::Gpu => "gpu",
        }
    }
}

fn default_streaming() -> crate::fluid::Streaming {
    crate::fluid::Streaming::Aa
}
fn default_boundary() -> BoundaryZ {
    BoundaryZ::Walls
}
fn default_precision() -> Precision {
    Precision::F64
}
fn default_initial() -> Initial {
    Initial::Couette
}

/// `[flow]`: the imposed shear.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Flow {
    /// Re = γ̇R²ρ/μ with R the capsule radius.
    pub reynolds: Option<f64>,
    /// γ̇ directly, in lattice units.
    pub shear_rate: Option<f64>,
    #[serde(default = "default_initial")]
    pub initial: Initial,
    #[serde(default)]
    pub body_force: [f64; 3],
    #[serde(default)]
    pub allow_high_mach: bool,
}

/// `[run]`: how long and how often to write.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Run {
    /// Number of time steps (integer).
    pub steps: Option<u64>,
    /// Duration in capillary times t* (runs with capsules).
    pub duration: Option<f64>,
    /// Output interval, in the unit of `steps` or `duration`.
    pub output_every: f64,
    /// VTK snapshot interval in the same unit; 0 disables snapshots.
    #[serde(default)]
    pub vtk_every: f64,
    /// Checkpoint interval in the same unit; 0 (the default) writes none on schedule. A
    /// checkpoint (`DIR/checkpoints/ckpt_<step>.bin`, the last 3 kept) holds everything
    /// `capsflow resume DIR` needs to continue the run bitwise; with an interval one is also
    /// written at the last step. SIGINT/SIGTERM always write one before the run stops.
    #[serde(default)]
    pub checkpoint_every: f64,
    /// Seconds between the plain progress lines printed when stderr is not a terminal (a
    /// batch job); > 0, default 60.
    #[serde(default = "default_progress_every_s")]
    pub progress_every_s: f64,
}

fn default_progress_every_s() -> f64 {
    60.0
}

/// Membrane law.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Law {
    Skalak,
    NeoHookean,
}

/// Mesh: icosphere subdivisions or a mesh file path.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(untagged)]
pub enum MeshSpec {
    Icosphere(usize),
    File(String),
}

/// `[capsule]`: the capsules' geometry and membrane (dimensionless numbers, docs/design.md §1).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Capsule {
    /// Rest radius R in lattice units.
    pub radius: f64,
    /// Icosphere subdivisions n (n = 11: 2420 faces) or a mesh file.
    #[serde(default = "default_mesh")]
    pub mesh: MeshSpec,
    #[serde(default = "default_law")]
    pub law: Law,
    /// Ca = γ̇Rμ/k_S (Krüger's k_S; Ca = Ca_G/3 in Barthès-Biesel's G_s convention).
    pub capillary: f64,
    /// Bq = μ_m/(μR).
    #[serde(default)]
    pub boussinesq: f64,
    /// C = k_α/k_S.
    #[serde(default = "default_one")]
    pub area_ratio: f64,
    /// E_M/k_S of the Maxwell branch of the standard linear solid; omitted: chosen
    /// automatically ([`crate::units::auto_maxwell_modulus`]).
    #[serde(default)]
    pub maxwell_modulus: Option<f64>,
    /// k_V in units of k_S/R.
    #[serde(default = "default_volume")]
    pub volume_modulus: f64,
    /// Helfrich bending modulus κ in units of k_S R² (0, the default and the paper's: no
    /// bending resistance; [`crate::membrane::bending`]).
    #[serde(default)]
    pub bending: f64,
    /// The node-scale bending viscosity c: every mesh edge resists the rate of its dihedral
    /// angle with a dashpot of bending viscosity c μ_m ℓ² (ℓ the edge's length), which
    /// vanishes like ℓ² under refinement ([`crate::membrane::hinge_viscosity`]). 0, the default:
    /// none. Acts only with membrane viscosity (Bq > 0).
    #[serde(default)]
    pub hinge_viscosity: f64,
    /// Capsule centres; default one capsule at the box centre.
    #[serde(default)]
    pub centres: Vec<[f64; 3]>,
    /// Arithmetic of the membrane face kernel: `"f64"` (the default) or `"f32"` (the same
    /// per-face mathematics in f32 lanes, twice as many faces per instruction; nodal forces and
    /// Maxwell states stay f64; forces within ~1e-6 of f64, docs/performance.md).
    #[serde(default)]
    pub force_precision: ForcePrecision,
}

/// Arithmetic of the membrane face kernel (defined with the force pass,
/// [`crate::membrane::ForcePrecision`]).
pub use crate::membrane::ForcePrecision;
fn default_mesh() -> MeshSpec {
    MeshSpec::Icosphere(11)
}
fn default_law() -> Law {
    Law::Skalak
}
/// Default k_V/(k_S/R).
pub const DEFAULT_VOLUME_MODULUS: f64 = 10.0;
fn default_volume() -> f64 {
    DEFAULT_VOLUME_MODULUS
}

/// How `[suspension]` places the capsules.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Packing {
    /// Random sequential addition (dilute and moderately dense suspensions, φ ≲ 0.3).
    #[default]
    Random,
    /// Sites of an fcc lattice, filled in a seeded random order (dense suspensions, the
    /// paper's φ = 0.4).
    Fcc,
}

/// `[suspension]`: many capsules of the `[capsule]` kind, placed automatically (the paper's
/// §3: surfaces at least one lattice spacing apart, clear of the walls).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Suspension {
    /// Volume fraction φ = N·(4/3)πR³/(Nx Ny Nz); N = round(φ Nx Ny Nz / V).
    #[serde(default)]
    pub volume_fraction: Option<f64>,
    /// Number of capsules N (instead of `volume_fraction`).
    #[serde(default)]
    pub count: Option<usize>,
    #[serde(default)]
    pub packing: Packing,
    /// Seed of the placement (the same seed gives the same layout on every machine).
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Minimum surface gap between capsules at the start, in Δx (the paper: 1).
    #[serde(default = "default_one")]
    pub gap: f64,
}
fn default_seed() -> u64 {
    1
}

/// IB interpolation kernel (defined with its delta functions, [`crate::ibm::kernel`]).
pub use crate::ibm::kernel::KernelKind;

/// `[ibm]`: immersed-boundary coupling.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ibm {
    #[serde(default)]
    pub kernel: KernelKind,
    /// How the nodes of a viscous membrane move: `"self_mobility"` (the default: the Maxwell
    /// branch's stiff part implicit against the kernel's self-mobility,
    /// [`crate::membrane::self_mobility`]) or `"explicit"` (x ← x + u Δt, the classical
    /// coupling, stable only for a soft spring: E_M ≤ 0.15 μ, 0.03 μ when capsules touch).
    #[serde(default)]
    pub viscous_move: ViscousMoveKind,
    /// Factor on the self-mobility Σ_x Δ(x_i − x)²/ρ₀ of `viscous_move = "self_mobility"`
    /// (> 0; default 1, the kernel's own one-step self-mobility). The move's slip grows with
    /// it and biases the answer: with the two-step mean, μ_r at φ = 0.4 moves by 0.3 % per
    /// doubling from 1 to 4 and by 1.1 % from 16 to 64, D̄ of one capsule by 0.27 % from 1 to
    /// 4 (docs/validation.md §7). Without the two-step mean a larger factor (64, the default
    /// before 2026-12-22) was needed to slow the face mode (§4, §6).
    #[serde(default = "default_self_mobility_scale")]
    pub self_mobility_scale: f64,
    /// Most conjugate-gradient iterations of the semi-implicit move per step (≥ 1).
    #[serde(default = "default_self_mobility_iterations")]
    pub self_mobility_iterations: usize,
    /// Relative residual at which the conjugate gradients of the semi-implicit move stop
    /// (0 < tolerance < 1; in the preconditioner's norm, relative to the right-hand side
    /// M⁻¹ u Δt − (1 − a) φ_v).
    #[serde(default = "default_self_mobility_tolerance")]
    pub self_mobility_tolerance: f64,
    /// Whether the semi-implicit move reads the mean of the velocities interpolated at this
    /// step and the one before, ½ (uⁿ + uⁿ⁻¹) (`true`, the default), instead of this step's
    /// (`false`, the scheme before 2026-12-22). The lagged drag of the stiff membrane modes
    /// otherwise feeds the lattice's mode that flips sign every step, which grows into the
    /// face mode of dense suspensions ([`crate::membrane::Capsules::two_step_mean`],
    /// docs/validation.md §7). Only runs with membrane viscosity and `viscous_move =
    /// "self_mobility"` are affected.
    #[serde(default = "default_true")]
    pub two_step_mean: bool,
    /// Correct every node move so that each capsule keeps its reference volume to second
    /// order (off by default; [`crate::membrane::self_mobility::constrain_volume`]): the
    /// immersed boundary leaks volume from squeezed capsules, which the penalty k_V only
    /// slows.
    #[serde(default)]
    pub volume_constraint: bool,
    /// Spread the nodal forces inside the fluid's sweep, row by row just before each row is
    /// collided (`true`, the default; [`crate::ibm::FusedSpread`]), or in a pass of its own
    /// before the fluid step (`false`). Bitwise the same results; the fused way saves the
    /// force field's round trip through memory (docs/performance.md). Distributed runs
    /// spread in a pass of their own (into the rows of each rank's block).
    #[serde(default = "default_true")]
    pub fused_spreading: bool,
}

fn default_true() -> bool {
    true
}

impl Default for Ibm {
    fn default() -> Self {
        Ibm {
            kernel: KernelKind::default(),
            viscous_move: ViscousMoveKind::default(),
            self_mobility_scale: DEFAULT_SELF_MOBILITY_SCALE,
            self_mobility_iterations: DEFAULT_SELF_MOBILITY_ITERATIONS,
            self_mobility_tolerance: DEFAULT_SELF_MOBILITY_TOLERANCE,
            two_step_mean: true,
            volume_constraint: false,
            fused_spreading: true,
        }
    }
}

impl Ibm {
    /// The node move these settings ask for.
    pub fn viscous_move(&self) -> crate::membrane::self_mobility::ViscousMove {
        use crate::membrane::self_mobility::ViscousMove;
        match self.viscous_move {
            ViscousMoveKind::Explicit => ViscousMove::Explicit,
            ViscousMoveKind::SelfMobility => ViscousMove::SelfMobility {
                scale: self.self_mobility_scale,
                iterations: self.self_mobility_iterations,
                tolerance: self.self_mobility_tolerance,
                two_step_mean: self.two_step_mean,
            },
        }
    }
}

/// `ibm.viscous_move`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ViscousMoveKind {
    Explicit,
    #[default]
    SelfMobility,
}

/// Default `ibm.self_mobility_scale`.
pub const DEFAULT_SELF_MOBILITY_SCALE: f64 = 1.0;
fn default_self_mobility_scale() -> f64 {
    DEFAULT_SELF_MOBILITY_SCALE
}
/// Default `ibm.self_mobility_iterations`.
pub const DEFAULT_SELF_MOBILITY_ITERATIONS: usize = crate::membrane::self_mobility::MAX_ITERATIONS;
fn default_self_mobility_iterations() -> usize {
    DEFAULT_SELF_MOBILITY_ITERATIONS
}
/// Default `ibm.self_mobility_tolerance`.
pub const DEFAULT_SELF_MOBILITY_TOLERANCE: f64 = crate::membrane::self_mobility::TOLERANCE;
fn default_self_mobility_tolerance() -> f64 {
    DEFAULT_SELF_MOBILITY_TOLERANCE
}

/// `[contact]`: the capsule–capsule and capsule–wall repulsion (docs/design.md §3; the paper's
/// §2.2.4): φ_ij = ε̄ [(1/d)² − (1/δ0)²] d̂ for d < δ0.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Contact {
    /// Interaction range δ0 in Δx (the paper: 1).
    #[serde(default = "default_contact_range")]
    pub range: f64,
    /// Strength ε̄ in units of k_S (the paper, after Aouane et al. 2021: 100/3).
    #[serde(default = "default_contact_strength")]
    pub strength: f64,
}
fn default_contact_range() -> f64 {
    crate::contact::PAPER_RANGE
}
fn default_contact_strength() -> f64 {
    crate::contact::PAPER_STRENGTH_PER_KS
}
impl Default for Contact {
    fn default() -> Self {
        Contact {
            range: default_contact_range(),
            strength: default_contact_strength(),
        }
    }
}

/// The whole configuration.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub domain: Domain,
    #[serde(default)]
    pub flow: Flow,
    pub run: Run,
    pub capsule: Option<Capsule>,
    #[serde(default)]
    pub suspension: Option<Suspension>,
    #[serde(default)]
    pub ibm: Ibm,
    #[serde(default)]
    pub contact: Contact,
    /// `[stability]`: limits of the instability checks ([`Limits`]).
    #[serde(default)]
    pub stability: Limits,
}

impl Config {
    /// Shear rate γ̇ (1/step) the configuration implies, 0 when none is imposed: from the
    /// Reynolds number γ̇R²/ν with ν = (τ − ½)/3 where there are capsules, else as given.
    pub fn shear_rate(&self) -> f64 {
        let nu = (self.domain.tau - 0.5) / 3.0;
        match (self.flow.reynolds, self.flow.shear_rate, &self.capsule) {
            (Some(re), _, Some(cap)) => re * nu / (cap.radius * cap.radius),
            (_, Some(g), _) => g,
            _ => 0.0,
        }
    }

    /// Wall speed U_w = γ̇H/2 with H = Nz (top wall +x, bottom −x; 0 in a periodic box).
    pub fn wall_speed(&self) -> f64 {
        if self.domain.boundary_z == BoundaryZ::Walls {
            self.shear_rate() * self.domain.size[2] as f64 / 2.0
        } else {
            0.0
        }
    }
}

/// Where each key was given, for messages: a line of the file or a `--set`.
#[derive(Debug, Clone, Default)]
pub struct Source {
    text: String,
    name: String,
    overridden: Vec<String>,
}

impl Source {
    /// "line N of FILE" for a dotted key, "--set KEY" if it came from the command line.
    pub fn locate(&self, key: &str) -> String {
        // the key itself, or a section that a --set key lies in (an unknown `--set bogus.key`
        // is reported at `bogus`)
        if let Some(k) = self
            .overridden
            .iter()
            .find(|k| *k == key || k.starts_with(&format!("{key}.")))
        {
            return format!("from --set {k}");
        }
        let (section, leaf) = match key.rsplit_once('.') {
            Some((s, l)) => (s, l),
            None => ("", key),
        };
        let mut current = String::new();
        for (n, line) in self.text.lines().enumerate() {
            let t = line.trim();
            if let Some(h) = t.strip_prefix('[') {
                current = h.trim_end_matches(']').trim().to_string();
                if current == key {
                    return format!("line {} of {}", n + 1, self.name);
                }
                continue;
            }
            if current == section {
                if let Some((k, _)) = t.split_once('=') {
                    if k.trim().trim_matches('"') == leaf {
                        return format!("line {} of {}", n + 1, self.name);
                    }
                }
            }
        }
        format!("not set in {}", self.name)
    }
}

/// A parsed configuration and where it came from.
#[derive(Debug, Clone)]
pub struct Loaded {
    pub config: Config,
    pub table: toml::Table,
    pub source: Source,
}

/// Reads a config file and applies `key=value` overrides.
pub fn load(path: &Path, overrides: &[String]) -> Result<Loaded, ConfigError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| ConfigError(format!("cannot read config {}: {e}", path.display())))?;
    parse(&text, &path.display().to_string(), overrides)
}

/// Parses config text (named `name` in messages) with overrides.
pub fn parse(text: &str, name: &str, overrides: &[String]) -> Result<Loaded, ConfigError> {
    let mut table: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| ConfigError(format!("{name}: {e}")))?;
    let mut source = Source {
        text: text.to_string(),
        name: name.to_string(),
        overridden: vec![],
    };
    for o in overrides {
        let key = apply_override(&mut table, o)?;
        source.overridden.push(key);
    }
    let value = toml::Value::Table(table.clone());
    let config: Config = serde_path_to_error::deserialize(value).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner().to_string();
        let inner = inner.lines().next().unwrap_or("").trim().to_string();
        // Point at the offending key itself, also where the path stops at its parent.
        let key = match unknown_field(&inner) {
            Some(f) if path == "." => f,
            Some(f) if !path.ends_with(&f) => format!("{path}.{f}"),
            _ => path,
        };
        ConfigError(format!(
            "config key `{key}` ({}): {inner}",
            source.locate(&key)
        ))
    })?;
    let loaded = Loaded {
        config,
        table,
        source,
    };
    validate(&loaded)?;
    Ok(loaded)
}

/// The field an "unknown field `x`" or "missing field `x`" message is about, so the message can
/// name the full key (`capsule.radius`, not `capsule` or `.`).
fn unknown_field(msg: &str) -> Option<String> {
    let rest = msg
        .strip_prefix("unknown field `")
        .or_else(|| msg.strip_prefix("missing field `"))?;
    Some(rest.split('`').next()?.to_string())
}

/// Applies one `section.key=value` override; the value is read as TOML (so `0.5`, `[1,2,3]`,
/// `true`, `"text"`), falling back to a bare string.
fn apply_override(table: &mut toml::Table, o: &str) -> Result<String, ConfigError> {
    let (key, raw) = o
        .split_once('=')
        .ok_or_else(|| ConfigError(format!("--set `{o}`: expected section.key=value")))?;
    let key = key.trim();
    let value: toml::Value = match format!("v = {}", raw.trim()).parse::<toml::Table>() {
        Ok(mut t) => t.remove("v").unwrap(),
        Err(_) => toml::Value::String(raw.trim().to_string()),
    };
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(ConfigError(format!("--set `{o}`: empty key segment")));
    }
    let mut t = table;
    for p in &parts[..parts.len() - 1] {
        let entry = t
            .entry(p.to_string())
            .or_insert_with(|| toml::Value::Table(Default::default()));
        t = entry
            .as_table_mut()
            .ok_or_else(|| ConfigError(format!("--set `{o}`: `{p}` is not a section")))?;
    }
    t.insert(parts[parts.len() - 1].to_string(), value);
    Ok(key.to_string())
}

/// The largest lattice accepted (2³² cells, 1.3 TB in f64).
pub const MAX_CELLS: u64 = 1 << 32;
/// The finest icosphere accepted (20 · 256² ≈ 1.3 million faces per capsule).
pub const MAX_SUBDIVISIONS: usize = 256;

fn positive(v: f64) -> bool {
    v.is_finite() && v > 0.0
}
fn non_negative(v: f64) -> bool {
    v.is_finite() && v >= 0.0
}

/// Range checks that serde cannot express; each names its key, line and the allowed range.
fn validate(l: &Loaded) -> Result<(), ConfigError> {
    let c = &l.config;
    let err = |key: &str, msg: String| {
        Err(ConfigError(format!(
            "config key `{key}` ({}): {msg}",
            l.source.locate(key)
        )))
    };
    if !(c.run.progress_every_s > 0.0 && c.run.progress_every_s.is_finite()) {
        return err(
            "run.progress_every_s",
            format!("must be > 0 seconds, got {}", c.run.progress_every_s),
        );
    }
    if c.domain.size.contains(&0) {
        return err(
            "domain.size",
            format!("every size must be at least 1, got {:?}", c.domain.size),
        );
    }
    let cells = c
        .domain
        .size
        .iter()
        .try_fold(1u64, |acc, &n| acc.checked_mul(n as u64));
    if cells.is_none_or(|n| n > MAX_CELLS) {
        return err(
            "domain.size",
            format!(
                "{:?} is more than {MAX_CELLS} lattice cells (each needs 304 bytes in f64)",
                c.domain.size
            ),
        );
    }
    if !(c.domain.tau.is_finite() && c.domain.tau > 0.5) {
        return err(
            "domain.tau",
            format!(
                "must be > 0.5 (viscosity (tau - 1/2)/3 > 0), got {}",
                c.domain.tau
            ),
        );
    }
    match (c.domain.collision, c.domain.trt_magic) {
        (Collision::Bgk, Some(_)) => {
            return err(
                "domain.trt_magic",
                "applies only with domain.collision = \"trt\" (BGK has one relaxation time)".into(),
            )
        }
        (Collision::Trt, Some(m)) if !(m.is_finite() && m > 0.0) => {
            return err(
                "domain.trt_magic",
                format!("must be a positive number (Λ = (τ − ½)(τ⁻ − ½)), got {m}"),
            )
        }
        _ => {}
    }
    match (c.flow.reynolds, c.flow.shear_rate) {
        (Some(_), Some(_)) => {
            return err(
                "flow.shear_rate",
                "give either flow.reynolds or flow.shear_rate, not both".into(),
            )
        }
        (Some(re), None) => {
            if !positive(re) {
                return err(
                    "flow.reynolds",
                    format!("must be a positive number, got {re}"),
                );
            }
            if c.capsule.is_none() {
                return err("flow.reynolds", "Re = shear_rate R²/ν needs the capsule radius: add [capsule] or give flow.shear_rate".into());
            }
        }
        (None, Some(g)) => {
            if !non_negative(g) {
                return err("flow.shear_rate", format!("must be ≥ 0, got {g}"));
            }
        }
        (None, None) => {}
    }
    if c.flow.body_force.iter().any(|v| !v.is_finite()) {
        return err("flow.body_force", "must be finite".into());
    }
    if c.domain.boundary_z == BoundaryZ::Periodic
        && c.flow.initial == Initial::Couette
        && c.shear_rate() > 0.0
    {
        return err("flow.initial", "a periodic box has no walls to shear it: use initial = \"rest\" or boundary_z = \"walls\"".into());
    }
    match (c.run.steps, c.run.duration) {
        (Some(_), Some(_)) => {
            return err(
                "run.duration",
                "give exactly one of run.steps and run.duration".into(),
            )
        }
        (None, None) => {
            return err(
                "run.steps",
                "give exactly one of run.steps (integer) and run.duration (in t*)".into(),
            )
        }
        (Some(0), None) => return err("run.steps", "must be at least 1".into()),
        (Some(_), None) => {
            for (key, v) in [
                ("output_every", c.run.output_every),
                ("vtk_every", c.run.vtk_every),
                ("checkpoint_every", c.run.checkpoint_every),
            ] {
                if v < 0.0 || v.fract() != 0.0 {
                    return err(
                        &format!("run.{key}"),
                        format!("with run.steps this is a whole number of steps ≥ 0, got {v}"),
                    );
                }
            }
        }
        (None, Some(d)) => {
            if c.capsule.is_none() {
                return err("run.duration", "duration is in capillary times t* and needs a [capsule] section; use run.steps".into());
            }
            if !positive(d) {
                return err("run.duration", format!("must be > 0, got {d}"));
            }
            for (key, v) in [
                ("vtk_every", c.run.vtk_every),
                ("checkpoint_every", c.run.checkpoint_every),
            ] {
                if !non_negative(v) {
                    return err(&format!("run.{key}"), format!("must be ≥ 0, got {v}"));
                }
            }
        }
    }
    if !positive(c.run.output_every) {
        return err(
            "run.output_every",
            format!("must be > 0, got {}", c.run.output_every),
        );
    }
    if let Some(cap) = &c.capsule {
        if !positive(cap.radius) {
            return err("capsule.radius", format!("must be > 0, got {}", cap.radius));
        }
        if !positive(cap.capillary) {
            return err(
                "capsule.capillary",
                format!("must be > 0, got {}", cap.capillary),
            );
        }
        if !non_negative(cap.boussinesq) {
            return err(
                "capsule.boussinesq",
                format!("must be ≥ 0, got {}", cap.boussinesq),
            );
        }
        if !positive(cap.area_ratio) {
            return err(
                "capsule.area_ratio",
                format!("must be > 0, got {}", cap.area_ratio),
            );
        }
        if c.ibm.self_mobility_iterations == 0 {
            return err(
                "ibm.self_mobility_iterations",
                "must be at least 1, got 0".into(),
            );
        }
        let tol = c.ibm.self_mobility_tolerance;
        if !(tol > 0.0 && tol < 1.0) {
            return err(
                "ibm.self_mobility_tolerance",
                format!("must be between 0 and 1 (exclusive), got {tol}"),
            );
        }
        if !positive(c.ibm.self_mobility_scale) {
            return err(
                "ibm.self_mobility_scale",
                format!("must be > 0, got {}", c.ibm.self_mobility_scale),
            );
        }
        if cap.maxwell_modulus.is_some_and(|m| !positive(m)) {
            return err(
                "capsule.maxwell_modulus",
                format!("E_M/k_S must be > 0, got {:?}", cap.maxwell_modulus),
            );
        }
        if !non_negative(cap.volume_modulus) {
            return err(
                "capsule.volume_modulus",
                format!("must be ≥ 0, got {}", cap.volume_modulus),
            );
        }
        if !non_negative(cap.bending) {
            return err(
                "capsule.bending",
                format!(
                    "κ/(k_S R²) must be ≥ 0 (0: no bending resistance, as in the paper), got {}",
                    cap.bending
                ),
            );
        }
        if !non_negative(cap.hinge_viscosity) {
            return err(
                "capsule.hinge_viscosity",
                format!(
                    "the bending viscosity in units of μ_m ℓ² must be ≥ 0 (0: none), got {}",
                    cap.hinge_viscosity
                ),
            );
        }
        if let MeshSpec::Icosphere(n) = cap.mesh {
            if !(1..=MAX_SUBDIVISIONS).contains(&n) {
                return err(
                    "capsule.mesh",
                    format!("icosphere subdivisions must be in 1..={MAX_SUBDIVISIONS} (20 n² faces), got {n}"),
                );
            }
        }
        if c.shear_rate() <= 0.0 {
            return err(
                "flow.reynolds",
                "capsules need a shear flow: set flow.reynolds or flow.shear_rate > 0".into(),
            );
        }
    }
    if let Some(s) = &c.suspension {
        let Some(cap) = &c.capsule else {
            return err(
                "suspension.volume_fraction",
                "a suspension needs a [capsule] section for its capsules' size and membrane".into(),
            );
        };
        if !cap.centres.is_empty() {
            return err(
                "capsule.centres",
                "give either capsule.centres or a [suspension] section, not both".into(),
            );
        }
        match (s.volume_fraction, s.count) {
            (Some(_), Some(_)) => {
                return err(
                    "suspension.count",
                    "give either suspension.volume_fraction or suspension.count, not both".into(),
                )
            }
            (None, None) => {
                return err(
                    "suspension.volume_fraction",
                    "give suspension.volume_fraction (0 < φ < 0.74) or suspension.count (≥ 1)"
                        .into(),
                )
            }
            (Some(phi), None) if !(phi.is_finite() && phi > 0.0 && phi < 0.74) => {
                return err(
                    "suspension.volume_fraction",
                    format!("must be in (0, 0.74) (0.74 is the densest sphere packing), got {phi}"),
                )
            }
            (None, Some(0)) => return err("suspension.count", "must be at least 1".into()),
            _ => {}
        }
        if !(s.gap.is_finite() && s.gap >= 0.0) {
            return err(
                "suspension.gap",
                format!("must be a surface gap ≥ 0 in lattice units, got {}", s.gap),
            );
        }
    }
    if !(c.contact.range.is_finite() && c.contact.range > 0.0 && c.contact.range <= 2.0) {
        return err(
            "contact.range",
            format!(
                "must be in (0, 2] lattice spacings (the paper: 1), got {}",
                c.contact.range
            ),
        );
    }
    if !(c.contact.strength.is_finite() && c.contact.strength >= 0.0) {
        return err(
            "contact.strength",
            format!(
                "must be ε̄/k_S ≥ 0 (the paper: 100/3; 0 switches contact off), got {}",
                c.contact.strength
            ),
        );
    }
    if let Err((key, msg)) = c.stability.check() {
        return err(&format!("stability.{key}"), msg);
    }
    let wall_speed = c.wall_speed();
    let wall_mach = wall_speed * 3f64.sqrt();
    if wall_mach >= 0.1 && !c.flow.allow_high_mach {
        let key = if c.flow.reynolds.is_some() {
            "flow.reynolds"
        } else {
            "flow.shear_rate"
        };
        return err(
            key,
            format!(
                "wall Mach number U_w·√3 = {:.3} must stay below 0.1 for the LB to be accurate (U_w = {:.3e}); \
                 lower the shear or set flow.allow_high_mach = true",
                wall_mach, wall_speed
            ),
        );
    }
    Ok(())
}

/// `[stability]`: limits of the instability checks (what each means and why the defaults:
/// [`crate::sim::stability`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Limits {
    /// Largest ∣ρ − 1∣ in any cell.
    pub density_band: f64,
    /// Largest local Mach number ∣u∣/c_s = ∣u∣√3.
    pub max_mach: f64,
    /// Largest relative drift of the total fluid mass from step 0.
    pub mass_drift: f64,
    /// Largest ∣V/V0 − 1∣ of a capsule.
    pub volume_error: f64,
    /// Smallest distance between nodes of different capsules, in Δx (0 disables this test).
    pub min_gap: f64,
    /// Largest amplitude of a staggered momentum mode (momentum along an axis alternating
    /// from plane to plane, [`crate::fluid::FieldStats::staggered`]) over the largest fluid
    /// speed (0 disables this test).
    pub staggered_mode: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            density_band: 0.1,
            max_mach: 0.3,
            mass_drift: 1e-6,
            volume_error: 0.05,
            min_gap: 0.05,
            staggered_mode: 0.05,
        }
    }
}

impl Limits {
    /// The first limit outside its allowed range, as (key under `stability.`, message).
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        let open01 = |v: f64| v.is_finite() && v > 0.0 && v < 1.0;
        if !(self.staggered_mode.is_finite() && (0.0..1.0).contains(&self.staggered_mode)) {
            return Err((
                "staggered_mode",
                format!(
                    "must be in [0, 1) of the largest fluid speed (0 disables), got {}",
                    self.staggered_mode
                ),
            ));
        }
        for (key, v) in [
            ("density_band", self.density_band),
            ("mass_drift", self.mass_drift),
            ("volume_error", self.volume_error),
        ] {
            if !open01(v) {
                return Err((key, format!("must be in (0, 1), got {v}")));
            }
        }
        if !(self.max_mach.is_finite() && self.max_mach > 0.0 && self.max_mach <= 1.0) {
            return Err((
                "max_mach",
                format!(
                    "must be in (0, 1] (|u| beyond the sound speed is meaningless), got {}",
                    self.max_mach
                ),
            ));
        }
        if !(self.min_gap.is_finite() && self.min_gap >= 0.0 && self.min_gap < 1.0) {
            return Err((
                "min_gap",
                format!(
                    "must be in [0, 1) lattice spacings (below the contact range δ0 = 1; 0 disables), got {}",
                    self.min_gap
                ),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const BASE: &str = "[domain]\nsize = [8, 6, 10]\ntau = 0.8\n\n[flow]\nshear_rate = 1e-3\n\n[run]\nsteps = 100\noutput_every = 10\n";

    #[test]
    fn parses_and_overrides() {
        let l = parse(
            BASE,
            "t.toml",
            &["domain.tau=0.9".into(), "run.steps=7".into()],
        )
        .unwrap();
        assert_eq!(l.config.domain.tau, 0.9);
        assert_eq!(l.config.run.steps, Some(7));
        assert_eq!(l.config.domain.size, [8, 6, 10]);
    }

    #[test]
    fn streaming_defaults_to_aa_accepts_two_lattice_and_names_the_allowed_values() {
        use crate::fluid::Streaming;
        let l = parse(BASE, "t.toml", &[]).unwrap();
        assert_eq!(l.config.domain.streaming, Streaming::Aa);
        let l = parse(BASE, "t.toml", &["domain.streaming=aa".into()]).unwrap();
        assert_eq!(l.config.domain.streaming, Streaming::Aa);
        let l = parse(BASE, "t.toml", &["domain.streaming=\"two-lattice\"".into()]).unwrap();
        assert_eq!(l.config.domain.streaming, Streaming::TwoLattice);
        let bad = BASE.replace("tau = 0.8", "tau = 0.8\nstreaming = \"ab\"");
        let e = parse(&bad, "t.toml", &[]).unwrap_err().0;
        assert!(
            e.contains("domain.streaming")
                && e.contains("line 4")
                && e.contains("`two-lattice`")
                && e.contains("`aa`"),
            "{e}"
        );
    }

    #[test]
    fn device_defaults_to_cpu_accepts_gpu_and_names_the_allowed_values() {
        let l = parse(BASE, "t.toml", &[]).unwrap();
        assert_eq!(l.config.domain.device, Device::Cpu);
        let l = parse(BASE, "t.toml", &["domain.device=\"gpu\"".into()]).unwrap();
        assert_eq!(l.config.domain.device, Device::Gpu);
        let e = parse(BASE, "t.toml", &["domain.device=\"cuda\"".into()])
            .unwrap_err()
            .0;
        assert!(
            e.contains("domain.device") && e.contains("`cpu`") && e.contains("`gpu`"),
            "{e}"
        );
    }

    /// Without the GPU backend compiled in, a GPU run is refused with how to get one.
    #[cfg(not(feature = "gpu"))]
    #[test]
    fn a_gpu_run_without_the_backend_says_how_to_build_it() {
        let l = parse(BASE, "t.toml", &["domain.device=\"gpu\"".into()]).unwrap();
        let d = crate::units::Derived::from_config(&l.config);
        let e = crate::sim::build_fluid(&l, &d).err().unwrap().to_string();
        assert!(
            e.contains("--features gpu") && e.contains("domain.device"),
            "{e}"
        );
    }

    #[test]
    fn force_precision_defaults_to_f64_accepts_f32_and_names_the_allowed_values() {
        let caps = format!("{BASE}\n[capsule]\nradius = 2.0\ncapillary = 0.1\n");
        let l = parse(&caps, "t.toml", &[]).unwrap();
        let fp = |l: &Loaded| l.config.capsule.as_ref().unwrap().force_precision;
        assert_eq!(fp(&l), ForcePrecision::F64);
        let l = parse(&caps, "t.toml", &["capsule.force_precision=f32".into()]).unwrap();
        assert_eq!(fp(&l), ForcePrecision::F32);
        let bad = caps.replace(
            "capillary = 0.1",
            "capillary = 0.1\nforce_precision = \"f16\"",
        );
        let e = parse(&bad, "t.toml", &[]).unwrap_err().0;
        assert!(
            e.contains("capsule.force_precision")
                && e.contains("line 15")
                && e.contains("`f64`")
                && e.contains("`f32`"),
            "{e}"
        );
    }

    #[test]
    fn errors_name_the_key_and_line() {
        let bad = BASE.replace("tau = 0.8", "tau = 0.5");
        let e = parse(&bad, "t.toml", &[]).unwrap_err().0;
        assert!(
            e.contains("domain.tau") && e.contains("line 3") && e.contains("> 0.5"),
            "{e}"
        );

        let bad = BASE.replace("tau = 0.8", "tau = 0.8\ntauu = 1");
        let e = parse(&bad, "t.toml", &[]).unwrap_err().0;
        assert!(e.contains("domain.tauu") && e.contains("line 4"), "{e}");

        let bad = BASE.replace("steps = 100", "steps = \"many\"");
        let e = parse(&bad, "t.toml", &[]).unwrap_err().0;
        assert!(e.contains("run.steps") && e.contains("line 9"), "{e}");

        let e = parse(BASE, "t.toml", &["domain.size=[0,4,4]".into()])
            .unwrap_err()
            .0;
        assert!(e.contains("domain.size") && e.contains("--set"), "{e}");

        let e = parse(BASE, "t.toml", &["flow.shear_rate=0.02".into()])
            .unwrap_err()
            .0;
        assert!(e.contains("Mach") && e.contains("flow.shear_rate"), "{e}");
        assert!(parse(
            BASE,
            "t.toml",
            &[
                "flow.shear_rate=0.02".into(),
                "flow.allow_high_mach=true".into()
            ]
        )
        .is_ok());

        let e = parse(
            BASE,
            "t.toml",
            &["domain.size=[100000,100000,100000]".into()],
        )
        .unwrap_err()
        .0;
        assert!(
            e.contains("domain.size") && e.contains("lattice cells"),
            "{e}"
        );
        let e = parse(BASE, "t.toml", &["run.checkpoint_every=2.5".into()])
            .unwrap_err()
            .0;
        assert!(
            e.contains("run.checkpoint_every") && e.contains("whole number"),
            "{e}"
        );

        let bad = BASE.replace("steps = 100", "steps = 100\nduration = 3.0");
        let e = parse(&bad, "t.toml", &[]).unwrap_err().0;
        assert!(e.contains("exactly one"), "{e}");

        for (set, key, says) in [
            ("contact.range=0", "contact.range", "(0, 2]"),
            ("contact.range=2.5", "contact.range", "(0, 2]"),
            ("contact.strength=-1", "contact.strength", "≥ 0"),
        ] {
            let e = parse(BASE, "t.toml", &[set.into()]).unwrap_err().0;
            assert!(e.contains(key) && e.contains(says), "{set}: {e}");
        }
        let l = parse(BASE, "t.toml", &["contact.strength=10".into()]).unwrap();
        assert_eq!(l.config.contact.strength, 10.0);
        assert_eq!(l.config.contact.range, 1.0);
    }

    #[test]
    fn the_collision_is_bgk_unless_asked_and_trt_takes_a_positive_magic_parameter() {
        // The default is TRT at Λ = ¼, which at τ = 1 is BGK.
        let l = parse(BASE, "t.toml", &["domain.tau=1.0".into()]).unwrap();
        assert_eq!(l.config.domain.collision, Collision::Trt);
        assert!(l.config.domain.rates().is_bgk());
        let l = parse(BASE, "t.toml", &["domain.collision=\"bgk\"".into()]).unwrap();
        assert!(l.config.domain.rates().is_bgk());
        let l = parse(
            BASE,
            "t.toml",
            &["domain.collision=\"trt\"".into(), "domain.tau=0.8".into()],
        )
        .unwrap();
        let r = l.config.domain.rates();
        // the default Λ = ¼: τ⁻ = ½ + ¼/0.3
        assert!((1.0 / r.minus - (0.5 + 0.25 / 0.3)).abs() < 1e-14, "{r:?}");
        for (set, says) in [
            (
                vec!["domain.collision=\"bgk\"", "domain.trt_magic=0.2"],
                "only with domain.collision",
            ),
            (
                vec!["domain.collision=\"trt\"", "domain.trt_magic=-1"],
                "positive",
            ),
            (vec!["domain.collision=\"mrt\""], "domain.collision"),
        ] {
            let set: Vec<String> = set.into_iter().map(String::from).collect();
            let e = parse(BASE, "t.toml", &set).unwrap_err().0;
            assert!(e.contains("domain.") && e.contains(says), "{set:?}: {e}");
        }
    }
}
