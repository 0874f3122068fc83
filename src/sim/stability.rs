//! Instability diagnosis (issue 7): checks of the fluid and capsule state that stop a run with
//! a message naming the step, the quantity, its value and limit, where it happened and what
//! usually causes it. The driver then writes a diagnostic snapshot of the failing state
//! (`DIR/diagnostic/`, see [`crate::sim::driver`]).
//!
//! What is checked, and when (the per-step cost stays negligible):
//!
//! | quantity | when | limit (`[stability]` key, default) |
//! | --- | --- | --- |
//! | NaN/Inf density or velocity | output times | none allowed |
//! | density ρ | output times | ∣ρ − 1∣ ≤ `density_band` (0.1) |
//! | local Mach number ∣u∣/c_s | output times | ≤ `max_mach` (0.3) |
//! | total mass drift ∣M/M0 − 1∣ | output times | ≤ `mass_drift` (1e-6) |
//! | staggered momentum mode ∣Σ (−1)^{x_a} j_a∣/N along each axis | output times | ≤ `staggered_mode` (0.05) of the largest ∣u∣ |
//! | NaN/Inf membrane node | every step (O(nodes)) | none allowed |
//! | node leaving the fluid | every step ([`crate::ibm::check_inside`]) | kernel stencil between the walls |
//! | capsule volume error ∣V/V0 − 1∣ | output times | ≤ `volume_error` (0.05) |
//! | a node inside another capsule | output times | none allowed |
//! | gap between nodes of different capsules | output times | ≥ `min_gap` Δx (0.05) |
//!
//! **Why these defaults.** The LB density fluctuation of a flow is δρ/ρ ≈ Ma² (with the Mach
//! number ∣u∣/c_s): the Mach limit 0.3, where the compressibility error of the weakly
//! compressible scheme reaches about 10 %, corresponds to δρ ≈ 0.09, hence the band 0.1. A
//! healthy capsule run stays orders of magnitude inside both: `examples/quick_capsule.toml`
//! (R = 5, Re = 0.05) keeps ∣ρ − 1∣ ≈ 1e-4 at Ca = 0.01 and 0.2 and 3e-4 at Bq = 10, with
//! ∣u∣/c_s ≤ 0.009 (the wall); wall Mach numbers are capped at 0.1 by the configuration check.
//! Leaving these limits means the flow is no longer the nearly incompressible one being
//! simulated, and is almost always the first sign of a blow-up. The scheme conserves
//! mass exactly up to round-off (≈ 10⁻¹² in f64, 10⁻⁷ over long f32 runs), so a drift of 10⁻⁶
//! means populations went non-physical. A volume error of 5 % is far beyond the ≈ 0.1 % that
//! the volume modulus k_V keeps in a resolved run. The contact repulsion
//! ([`crate::contact`]) grows as 1/d² below δ0 = 1 Δx and keeps nodes of different capsules
//! at d ≳ 0.3 Δx in a stable run; a node at 0.05 Δx of another capsule's node (where the
//! repulsion is 400 ε̄) or inside another capsule means the contact has failed.
//!
//! **The staggered mode.** Σ_x (−1)^x j_x over a periodic box of even Nx only changes sign in a
//! lattice Boltzmann step, whatever the collision (streaming moves the populations with
//! c_x = ±1 by one plane, and the collision conserves momentum); only the alternating part of
//! the force changes it. Viscosity does not damp it, and a kernel without the even–odd
//! condition (Σ_even φ = Σ_odd φ = ½; the two-point kernel has weights 1 − f and f) both spreads
//! force into it and reads velocity from it. In the dense elastic suspensions of
//! docs/results.md it grew by about 0.13 % per step until it swamped the flow (6.5× the wall
//! speed after 15 000 steps). A healthy run keeps it below 10⁻⁴ of the largest speed (the
//! dilute and viscous runs there); at 0.3 % the measured rheology was within 1 % of a run
//! whose mode stayed 30 times smaller. The limit, 5 %, stops a run where the mode has become a
//! visible part of the flow, a few t* before it swamps it.
//!
//! **Diagnosis.** Whichever check stops a run, the failing state can point to a cause of its
//! own ([`Instability::diagnosis`]): with membrane viscosity, a viscous tension that alternates
//! from face to face ([`face_mode_diagnosis`]) is the face-scale mode of the viscous move
//! (docs/validation.md §6), which grows until the fluid's density or Mach limit trips, and for
//! which those checks' usual advice (a lower Re) makes things worse.
//!
//! **Overlap test**: [`crate::contact::overlap`] (winding numbers, only for the nodes that can
//! be inside another capsule).

// An instability is built once, on the way out of a run: its size in the `Err` variant costs
// nothing that matters.
#![allow(clippy::result_large_err)]

use crate::ibm::WallError;
use crate::sim::coupled::Coupled;
use crate::sim::FluidSolver;
use crate::units::Derived;
use serde::Serialize;
use std::fmt;
use std::path::PathBuf;

pub use crate::config::Limits;
use crate::contact::overlap::mean;
pub use crate::contact::overlap::{find_overlap, winding_number, Body, Overlap};

/// The step (and time) a check refers to.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct When {
    pub step: u64,
    /// In t* for runs with capsules, in steps otherwise.
    pub time: f64,
    pub unit: &'static str,
}

impl When {
    pub fn of(d: &Derived, step: u64) -> Self {
        let capsule = d.capsule.as_ref().is_some_and(|c| c.t_star > 0.0);
        Self {
            step,
            time: d.time_of(step),
            unit: if capsule { "t/t*" } else { "steps" },
        }
    }

    /// A step of a run without a time unit (tests, benchmarks).
    pub fn step(step: u64) -> Self {
        Self {
            step,
            time: step as f64,
            unit: "steps",
        }
    }
}

/// What went wrong.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Kind {
    NonFinite,
    Density,
    Mach,
    MassDrift,
    StaggeredMode,
    VolumeError,
    NodeOutside,
    Overlap,
    ContactGap,
}

/// Where it went wrong.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(rename_all = "snake_case", tag = "type")]
pub enum Location {
    /// A lattice cell (dense index and coordinates).
    Cell {
        index: usize,
        x: usize,
        y: usize,
        z: usize,
    },
    /// A membrane node (local index within its capsule).
    Node {
        capsule: usize,
        node: usize,
        position: [f64; 3],
    },
    /// A whole capsule (at its node mean).
    Capsule { capsule: usize, centre: [f64; 3] },
    /// A node of `capsule` inside capsule `other`.
    Inside {
        capsule: usize,
        node: usize,
        position: [f64; 3],
        other: usize,
    },
    /// The closest nodes of two capsules.
    Pair {
        capsule: usize,
        node: usize,
        position: [f64; 3],
        other: usize,
        other_node: usize,
    },
    /// The whole lattice.
    Lattice,
}

/// A value for a message: plain with 6 decimals where that shows it well (a density 0.999887),
/// otherwise in scientific notation (a drift 3.2e-7).
fn number(v: f64) -> String {
    if v == 0.0 || (1e-2..1e4).contains(&v.abs()) {
        format!("{v:.6}")
    } else {
        format!("{v:.4e}")
    }
}

fn xyz(p: &[f64; 3]) -> String {
    format!("({:.3}, {:.3}, {:.3})", p[0], p[1], p[2])
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Location::Cell { x, y, z, .. } => write!(f, "cell ({x}, {y}, {z})"),
            Location::Node {
                capsule,
                node,
                position,
            } => write!(f, "capsule {capsule}, node {node} at {}", xyz(position)),
            Location::Capsule { capsule, centre } => {
                write!(f, "capsule {capsule} (centred at {})", xyz(centre))
            }
            Location::Inside {
                capsule,
                node,
                position,
                other,
            } => write!(
                f,
                "capsule {capsule}, node {node} at {}, inside capsule {other}",
                xyz(position)
            ),
            Location::Pair {
                capsule,
                node,
                position,
                other,
                other_node,
            } => write!(
                f,
                "capsule {capsule}, node {node} at {} and capsule {other}, node {other_node}",
                xyz(position)
            ),
            Location::Lattice => write!(f, "the whole lattice"),
        }
    }
}

/// An instability: stops the run (through `anyhow`, downcastable) and goes into
/// `diagnostic.json`.
#[derive(Clone, Debug, PartialEq, Serialize, thiserror::Error)]
pub struct Instability {
    pub kind: Kind,
    pub step: u64,
    pub time: f64,
    pub time_unit: &'static str,
    /// What was measured, e.g. "density ρ".
    pub quantity: &'static str,
    /// Its value (NaN for a non-finite state).
    pub value: f64,
    /// What is allowed, e.g. "0.9 ≤ ρ ≤ 1.1".
    pub limit: String,
    pub location: Location,
    /// What usually causes it and what to change.
    pub cause: &'static str,
    /// What the failing state shows beyond the check that stopped it, when it points to a
    /// cause of its own ([`face_mode_diagnosis`]); set with the diagnostic snapshot.
    pub diagnosis: Option<String>,
    /// The folder of the diagnostic snapshot, once written.
    pub snapshot: Option<PathBuf>,
    /// Why the snapshot could not be written, if it could not.
    pub snapshot_error: Option<String>,
}

impl fmt::Display for Instability {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "unstable at step {}", self.step)?;
        if self.time_unit != "steps" {
            write!(f, " ({} = {:.4})", self.time_unit, self.time)?;
        }
        write!(
            f,
            ": {} = {} at {}; allowed: {}. Usually: {}",
            self.quantity,
            number(self.value),
            self.location,
            self.limit,
            self.cause
        )?;
        if let Some(d) = &self.diagnosis {
            write!(f, "\n{d}")?;
        }
        if let Some(p) = &self.snapshot {
            write!(
                f,
                "\ndiagnostic snapshot of the failing state in {}",
                p.display()
            )?;
        }
        if let Some(e) = &self.snapshot_error {
            write!(f, "\nthe diagnostic snapshot could not be written: {e}")?;
        }
        Ok(())
    }
}

const CAUSE_NON_FINITE: &str =
    "the forces are too stiff for the time step: k_S too large in lattice units (lower Re or \
    raise R), E_M too stiff for the chosen Bq, k_V too large, or the Mach number too high";
const CAUSE_DENSITY: &str = "strong localised forces (membrane, volume or contact forces too stiff for the time step: \
    lower Re or raise R; E_M too stiff for the chosen Bq) or a body force too strong; the flow is no longer nearly \
    incompressible";
const CAUSE_MACH: &str = "forces accelerate the fluid locally: membrane forces too stiff for the time step (k_S too \
    large in lattice units: lower Re or raise R; E_M too stiff for the chosen Bq) or a strong body force; or the wall \
    speed is too high (lower the shear rate or Re; flow.allow_high_mach lets the wall Mach number exceed 0.1)";
const CAUSE_MASS: &str = "the scheme conserves mass to round-off, so populations have gone non-physical somewhere \
    (see the density and Mach number in fluid.csv), or f32 storage over a very long run (use precision = \"f64\")";
const CAUSE_NODE: &str =
    "the membrane forces are too stiff for the time step: k_S too large in lattice units (lower \
    Re or raise R), E_M too stiff for the chosen Bq, or k_V too large";
const CAUSE_VOLUME: &str = "the membrane forces are too stiff for the time step (Ca too small for this Re and R, E_M \
    too stiff for the chosen Bq, k_V too large), the capsule was torn by the flow (Ca too large for the mesh), or it \
    is squeezed (pressed against other capsules or a wall, external forces; a larger capsule.volume_modulus resists)";
const CAUSE_WALL: &str = "the capsule is too close to a wall or stretched to it (Ca or the shear too large for the \
    gap) or pushed there by an external force; place it farther from the walls, use a taller box or a narrower IB \
    kernel";
const CAUSE_STAGGERED: &str = "the fluid's momentum along one axis alternates in sign from lattice plane to lattice \
    plane across the whole box. The lattice Boltzmann step leaves that mode unchanged up to its sign for every collision \
    (it is a staggered invariant of the streaming), so the viscosity does not damp it, and a kernel without the even–odd \
    condition (the two-point and 3-point kernels: their weights on even and odd cells differ) couples the membrane nodes \
    to it: in dense suspensions the coupled step can feed it until it swamps the flow (docs/results.md). The outputs up \
    to here hold; ibm.kernel = \"peskin4\" satisfies the even–odd condition, so its nodes neither feed nor feel the mode";
const CAUSE_OVERLAP: &str = "the contact repulsion failed to keep the capsules apart: the time step is too large for \
    the contact stiffness ε̄ = (100/3) k_S (lower Re or raise R), capsules were placed too close, or they are \
    driven together too hard (external node forces, high shear)";

/// One pass over the lattice at an output time: the largest speed (as `fluid.csv` reports
/// it), the density extremes, the first non-finite cell, and the total mass.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FluidScan {
    pub size: [usize; 3],
    /// Largest |u| (∞ if a cell is not finite) and its cell: the first in index order.
    pub max_speed: f64,
    pub max_speed_cell: usize,
    pub rho_min: (f64, usize),
    pub rho_max: (f64, usize),
    /// The first cell (index order) whose density or velocity is NaN or infinite, with its
    /// density and speed.
    pub non_finite: Option<(usize, f64, f64)>,
    /// Total mass ([`FluidSolver::mass`]).
    pub mass: f64,
    /// The largest staggered momentum mode per cell, ∣Σ (−1)^{x_a} j_a∣ / N, and its axis a
    /// (the first of equal ones; [`crate::fluid::FieldStats::staggered`]).
    pub staggered: (f64, usize),
}

/// Scans the lattice ([`FluidSolver::stats`]: rows in parallel, combined in index order, so
/// the result depends neither on the thread count nor on the number of MPI ranks; ties go to
/// the lower index).
pub fn scan_fluid(fl: &dyn FluidSolver) -> FluidScan {
    let s = fl.stats();
    FluidScan {
        size: fl.size(),
        max_speed: s.max_speed.0,
        max_speed_cell: s.max_speed.1,
        rho_min: s.rho_min,
        rho_max: s.rho_max,
        non_finite: s.non_finite,
        mass: s.mass,
        staggered: staggered_amplitude(&s, fl.size()),
    }
}

/// The largest of the three staggered modes of `s` per cell and its axis. Only axes with an
/// even number of cells count: along an odd one the alternating sign does not close around
/// the periodic box, there is no such invariant, and a uniform flow would show as 1/n of it.
fn staggered_amplitude(s: &crate::fluid::FieldStats, size: [usize; 3]) -> (f64, usize) {
    let n = size.iter().product::<usize>().max(1) as f64;
    (0..3).fold((0.0, 0), |best, a| {
        let v = if size[a].is_multiple_of(2) {
            s.staggered[a].abs() / n
        } else {
            0.0
        };
        if v > best.0 {
            (v, a)
        } else {
            best
        }
    })
}

fn cell(size: [usize; 3], index: usize) -> Location {
    let [nx, ny, _] = size;
    Location::Cell {
        index,
        x: index % nx,
        y: (index / nx) % ny,
        z: index / (nx * ny),
    }
}

/// Checks a scan against the limits; `m0` is the mass at step 0.
pub fn check_fluid(s: &FluidScan, m0: f64, lim: &Limits, at: When) -> Result<(), Instability> {
    let fail = |kind, quantity, value, limit, location, cause| {
        instability(at, kind, quantity, value, limit, location, cause)
    };
    if let Some((idx, rho, speed)) = s.non_finite {
        let (q, v) = if rho.is_finite() {
            ("fluid speed |u|", speed)
        } else {
            ("fluid density ρ", rho)
        };
        return Err(fail(
            Kind::NonFinite,
            q,
            v,
            "finite values".into(),
            cell(s.size, idx),
            CAUSE_NON_FINITE,
        ));
    }
    let (lo, hi) = (1.0 - s.rho_min.0, s.rho_max.0 - 1.0);
    if lo.max(hi) > lim.density_band {
        let (rho, idx) = if lo >= hi { s.rho_min } else { s.rho_max };
        return Err(fail(
            Kind::Density,
            "density ρ",
            rho,
            format!(
                "{} ≤ ρ ≤ {} ([stability] density_band = {})",
                1.0 - lim.density_band,
                1.0 + lim.density_band,
                lim.density_band
            ),
            cell(s.size, idx),
            CAUSE_DENSITY,
        ));
    }
    let mach = s.max_speed * 3f64.sqrt();
    if mach > lim.max_mach {
        return Err(fail(
            Kind::Mach,
            "local Mach number |u|/c_s",
            mach,
            format!("≤ {} ([stability] max_mach)", lim.max_mach),
            cell(s.size, s.max_speed_cell),
            CAUSE_MACH,
        ));
    }
    if lim.staggered_mode > 0.0
        && s.max_speed > 0.0
        && s.staggered.0 > lim.staggered_mode * s.max_speed
    {
        return Err(fail(
            Kind::StaggeredMode,
            [
                "staggered momentum mode along x (Σ (−1)^x j_x / N) over the largest fluid speed",
                "staggered momentum mode along y (Σ (−1)^y j_y / N) over the largest fluid speed",
                "staggered momentum mode along z (Σ (−1)^z j_z / N) over the largest fluid speed",
            ][s.staggered.1],
            s.staggered.0 / s.max_speed,
            format!("≤ {} ([stability] staggered_mode)", lim.staggered_mode),
            Location::Lattice,
            CAUSE_STAGGERED,
        ));
    }
    let drift = s.mass / m0 - 1.0;
    if drift.abs() > lim.mass_drift {
        return Err(fail(
            Kind::MassDrift,
            "relative drift of the total mass M/M0 − 1",
            drift,
            format!("|M/M0 − 1| ≤ {:e} ([stability] mass_drift)", lim.mass_drift),
            Location::Lattice,
            CAUSE_MASS,
        ));
    }
    Ok(())
}

fn instability(
    at: When,
    kind: Kind,
    quantity: &'static str,
    value: f64,
    limit: String,
    location: Location,
    cause: &'static str,
) -> Instability {
    Instability {
        kind,
        step: at.step,
        time: at.time,
        time_unit: at.unit,
        quantity,
        value,
        limit,
        location,
        cause,
        diagnosis: None,
        snapshot: None,
        snapshot_error: None,
    }
}

/// The diagnosis of a failed run with membrane viscosity whose viscous tension is dominated
/// by the face-to-face mode ([`crate::membrane::face_mode`]: r above
/// [`crate::membrane::face_mode::FACE_MODE_RATIO`]), naming the remedies measured in
/// docs/validation.md §4 and §6; `None` when the tension is smooth or there is none.
pub fn face_mode_diagnosis(sys: &Coupled) -> Option<String> {
    use crate::membrane::face_mode::FACE_MODE_RATIO;
    use crate::membrane::self_mobility::ViscousMove;
    let r = sys.capsules.face_mode().ratio().filter(|r| r.is_finite())?;
    if r <= FACE_MODE_RATIO {
        return None;
    }
    let (scale, mean) = match sys.viscous_move {
        ViscousMove::SelfMobility {
            scale,
            two_step_mean,
            ..
        } => (format!("now {scale}"), two_step_mean),
        ViscousMove::Explicit => ("the explicit move is in use".into(), false),
    };
    let cure = if mean {
        "What holds it longer (docs/validation.md §4, §6): a larger ibm.self_mobility_scale"
    } else {
        "ibm.two_step_mean = true (the default with ibm.viscous_move = \"self_mobility\") \
         removes its cause, the one-step lag of the nodes' drag on the lattice's mode that flips \
         sign every step (docs/validation.md §7). Without it, what holds it longer: a larger \
         ibm.self_mobility_scale"
    };
    Some(format!(
        "The membranes' viscous tension alternates from face to face (face-mode ratio r = {r:.2}; a \
         smooth tension gives 0.2–0.35): this is the face-scale mode of the membrane viscosity, which \
         grows by a constant factor per step until the membrane crumples, not a force too stiff for \
         the fluid. {cure} ({scale}), ibm.kernel = \"peskin3\", or a mesh with edges nearer 1 Δx."
    ))
}

/// Every membrane node is finite (cheap: run before every coupled step).
pub fn check_nodes(sys: &Coupled, at: When) -> Result<(), Instability> {
    let pos = sys.capsules.positions();
    if let Some(n) = pos.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
        let (capsule, node) = sys.capsule_of(n);
        let p = pos[n];
        let value = p.into_iter().find(|v| !v.is_finite()).unwrap_or(f64::NAN);
        return Err(instability(
            at,
            Kind::NonFinite,
            "membrane node coordinate",
            value,
            "finite values".into(),
            Location::Node {
                capsule,
                node,
                position: p,
            },
            CAUSE_NODE,
        ));
    }
    Ok(())
}

/// The instability of a node whose kernel stencil reaches through a wall.
pub fn node_outside(sys: &Coupled, e: &WallError, at: When) -> Instability {
    let n = sys.capsules.node_range(e.capsule).start + e.node;
    let position = sys
        .capsules
        .positions()
        .get(n)
        .copied()
        .unwrap_or([f64::NAN, f64::NAN, e.z]);
    instability(
        at,
        Kind::NodeOutside,
        "membrane node height z",
        e.z,
        format!(
            "the {:?} kernel's stencil within lattice planes 0..={} (it reaches plane {}); walls at z = -0.5 and {}",
            e.kernel,
            e.nz - 1,
            e.plane,
            e.nz as f64 - 0.5
        ),
        Location::Node {
            capsule: e.capsule,
            node: e.node,
            position,
        },
        CAUSE_WALL,
    )
}

/// The output-time capsule checks: finite nodes, overlaps and gaps between capsules (first: an
/// overlap also explains a volume error), volume errors (from the last force pass).
pub fn check_capsules(sys: &Coupled, lim: &Limits, at: When) -> Result<(), Instability> {
    check_nodes(sys, at)?;
    let caps = &sys.capsules;
    let bodies: Vec<Body> = (0..caps.len())
        .map(|c| Body {
            positions: &caps.positions()[caps.node_range(c)],
            faces: caps.faces_of(c),
        })
        .collect();
    let [nx, ny, nz] = sys.grid.size.map(|n| n as f64);
    let periodic = [Some(nx), Some(ny), sys.grid.periodic_z.then_some(nz)];
    let found = match find_overlap(&bodies, periodic, lim.min_gap) {
        None => None,
        Some(Overlap::Inside {
            capsule,
            node,
            other,
            winding,
        }) => Some(instability(
            at,
            Kind::Overlap,
            "winding number of another capsule's surface around a node",
            winding,
            "|w| ≤ 0.5 (no node inside another capsule)".into(),
            Location::Inside {
                capsule,
                node,
                position: bodies[capsule].positions[node],
                other,
            },
            CAUSE_OVERLAP,
        )),
        Some(Overlap::Gap {
            capsule,
            node,
            other,
            other_node,
            distance,
        }) => Some(instability(
            at,
            Kind::ContactGap,
            "distance between nodes of different capsules",
            distance,
            format!("≥ {} Δx ([stability] min_gap)", lim.min_gap),
            Location::Pair {
                capsule,
                node,
                position: bodies[capsule].positions[node],
                other,
                other_node,
            },
            CAUSE_OVERLAP,
        )),
    };
    if let Some(e) = found {
        return Err(e);
    }
    for (c, st) in caps.stats().iter().enumerate() {
        let v0 = caps.template(caps.template_of(c)).reference.volume0;
        let err = st.volume / v0 - 1.0;
        if !err.is_finite() || err.abs() > lim.volume_error {
            return Err(instability(
                at,
                Kind::VolumeError,
                "volume error V/V0 − 1",
                err,
                format!(
                    "|V/V0 − 1| ≤ {} ([stability] volume_error)",
                    lim.volume_error
                ),
                Location::Capsule {
                    capsule: c,
                    centre: mean(&caps.positions()[caps.node_range(c)]),
                },
                CAUSE_VOLUME,
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_out_of_range_name_their_key() {
        assert!(Limits::default().check().is_ok());
        let l = Limits {
            max_mach: 2.0,
            ..Default::default()
        };
        assert_eq!(l.check().unwrap_err().0, "max_mach");
        let l = Limits {
            density_band: f64::NAN,
            ..Default::default()
        };
        assert_eq!(l.check().unwrap_err().0, "density_band");
    }
}
