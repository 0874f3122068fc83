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
//! **Overlap test.** For every pair of capsules whose bounding spheres (around the node mean,
//! minimum image in the periodic directions) come within two edge lengths, a node of one
//! capsule is inside the other when the winding number of the other's closed surface around it
//! (the solid angle it subtends / 4π, exact for any closed triangulated surface, convex or not)
//! exceeds ½. Only the nodes that can be inside are tested ([`find_overlap`]: those within
//! ℓ_A + ℓ_B of the other capsule's nodes), and the nearest-node distances that select them also
//! give the gap. Measured for two 2420-face ellipsoids (D ≈ 0.3) side by side 0.3 Δx apart, the
//! worst case for the bounding-sphere filter: 5 ms per touching pair on 2 cores (25 ms testing
//! every node in the bounding sphere), only at output times,
//! nothing for capsules apart. An overlap shallower than a mesh spacing, with no node inside the
//! other surface, shows up as a small gap instead.

// An instability is built once, on the way out of a run: its size in the `Err` variant costs
// nothing that matters.
#![allow(clippy::result_large_err)]

use crate::ibm::WallError;
use crate::sim::coupled::Coupled;
use crate::sim::FluidSolver;
use crate::units::Derived;
use rayon::prelude::*;
use serde::Serialize;
use std::fmt;
use std::path::PathBuf;

pub use crate::config::Limits;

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
    }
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
        snapshot: None,
        snapshot_error: None,
    }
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

/// One coupled step with its per-step checks: finite nodes before it, every stencil between
/// the walls (the step's own check).
pub fn coupled_step(sys: &mut Coupled, at: When) -> Result<(), Instability> {
    sys.agree_nodes();
    check_nodes(sys, at)?;
    sys.step().map_err(|e| node_outside(sys, &e, at))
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

/// A capsule's surface for [`find_overlap`]: unwrapped node positions and faces indexing them,
/// oriented outwards.
#[derive(Clone, Copy)]
pub struct Body<'a> {
    pub positions: &'a [[f64; 3]],
    pub faces: &'a [[u32; 3]],
}

/// What [`find_overlap`] found.
#[derive(Clone, Debug, PartialEq)]
pub enum Overlap {
    /// Node `node` of `capsule` lies inside `other` (winding number `winding`).
    Inside {
        capsule: usize,
        node: usize,
        other: usize,
        winding: f64,
    },
    /// The closest nodes of two capsules are `distance` apart, below the gap limit.
    Gap {
        capsule: usize,
        node: usize,
        other: usize,
        other_node: usize,
        distance: f64,
    },
}

fn mean(p: &[[f64; 3]]) -> [f64; 3] {
    let n = p.len().max(1) as f64;
    let s = p
        .iter()
        .fold([0.0; 3], |a, x| [a[0] + x[0], a[1] + x[1], a[2] + x[2]]);
    [s[0] / n, s[1] / n, s[2] / n]
}

/// Minimum-image difference a − b (`periodic[k]` = the box length if direction k is periodic).
fn diff(a: &[f64; 3], b: &[f64; 3], periodic: &[Option<f64>; 3]) -> [f64; 3] {
    let mut d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    for k in 0..3 {
        if let Some(l) = periodic[k] {
            d[k] -= l * (d[k] / l).round();
        }
    }
    d
}

fn norm(d: &[f64; 3]) -> f64 {
    (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
}

/// The winding number of a closed triangulated surface around p: Σ solid angles / 4π
/// (van Oosterom & Strackee 1983); ±1 inside, 0 outside.
pub fn winding_number(positions: &[[f64; 3]], faces: &[[u32; 3]], p: [f64; 3]) -> f64 {
    let mut omega = 0.0;
    for f in faces {
        let [a, b, c] = f.map(|i| {
            let v = positions[i as usize];
            [v[0] - p[0], v[1] - p[1], v[2] - p[2]]
        });
        let (la, lb, lc) = (norm(&a), norm(&b), norm(&c));
        let dot = |u: &[f64; 3], v: &[f64; 3]| u[0] * v[0] + u[1] * v[1] + u[2] * v[2];
        let cross = [
            b[1] * c[2] - b[2] * c[1],
            b[2] * c[0] - b[0] * c[2],
            b[0] * c[1] - b[1] * c[0],
        ];
        let num = dot(&a, &cross);
        let den = la * lb * lc + dot(&a, &b) * lc + dot(&a, &c) * lb + dot(&b, &c) * la;
        omega += 2.0 * num.atan2(den);
    }
    omega / (4.0 * std::f64::consts::PI)
}

/// The longest edge of a closed surface.
fn longest_edge(b: &Body) -> f64 {
    b.faces
        .iter()
        .flat_map(|f| [(f[0], f[1]), (f[1], f[2]), (f[2], f[0])])
        .map(|(i, j)| {
            let (p, q) = (b.positions[i as usize], b.positions[j as usize]);
            norm(&[p[0] - q[0], p[1] - q[1], p[2] - q[2]])
        })
        .fold(0.0, f64::max)
}

/// The first overlap (capsule pairs in order) among closed surfaces: a node inside another
/// capsule, else the closest pair of nodes of different capsules if nearer than `min_gap`.
/// Positions are unwrapped; `periodic[k]` is the box length of a periodic direction.
///
/// Only nodes that can be inside get the (costly) winding-number test: if a node of A lies
/// inside B, A's surface crosses B's (or A lies wholly inside B), and the inner end of a
/// crossing edge is within ℓ_A + ℓ_B (the longest edges) of a node of B. So the test runs on
/// the nodes of A that are that close to a node of B, plus A's node nearest B's centre (for A
/// wholly inside B); the distances come from a brute-force pass over the nodes of each in the
/// other's bounding sphere (widened by ℓ_A + ℓ_B), which also gives the gap.
pub fn find_overlap(bodies: &[Body], periodic: [Option<f64>; 3], min_gap: f64) -> Option<Overlap> {
    let centre: Vec<[f64; 3]> = bodies.iter().map(|b| mean(b.positions)).collect();
    let radius: Vec<f64> = bodies
        .iter()
        .zip(&centre)
        .map(|(b, c)| {
            b.positions
                .iter()
                .map(|p| norm(&[p[0] - c[0], p[1] - c[1], p[2] - c[2]]))
                .fold(0.0, f64::max)
        })
        .collect();
    let edge: Vec<f64> = bodies.iter().map(longest_edge).collect();
    for a in 0..bodies.len() {
        for b in a + 1..bodies.len() {
            let reach = edge[a] + edge[b];
            let margin = reach.max(min_gap);
            let d = norm(&diff(&centre[a], &centre[b], &periodic));
            if d.is_nan() || d >= radius[a] + radius[b] + margin {
                continue;
            }
            // Nodes of `x` in the widened bounding sphere of `y`, as positions near `y`'s
            // image, with their distance from its centre.
            let near = |x: usize, y: usize| -> Vec<(usize, [f64; 3], f64)> {
                bodies[x]
                    .positions
                    .iter()
                    .enumerate()
                    .filter_map(|(i, p)| {
                        let r = diff(p, &centre[y], &periodic);
                        let dr = norm(&r);
                        (dr < radius[y] + margin).then(|| {
                            let c = centre[y];
                            (i, [c[0] + r[0], c[1] + r[1], c[2] + r[2]], dr)
                        })
                    })
                    .collect()
            };
            let (na, nb) = (near(a, b), near(b, a));
            // Each candidate's nearest candidate of the other capsule, (distance, index): the
            // images of `from` lie near the other's centre, where its unwrapped nodes are.
            let nearest =
                |from: &[(usize, [f64; 3], f64)], to: usize, of: &[(usize, [f64; 3], f64)]| {
                    from.par_iter()
                        .map(|(_, p, _)| {
                            let best = of
                                .iter()
                                .map(|&(j, _, _)| {
                                    let q = bodies[to].positions[j];
                                    let d = [p[0] - q[0], p[1] - q[1], p[2] - q[2]];
                                    (d[0] * d[0] + d[1] * d[1] + d[2] * d[2], j)
                                })
                                .fold((f64::INFINITY, 0), |m, v| if v.0 < m.0 { v } else { m });
                            (best.0.sqrt(), best.1)
                        })
                        .collect::<Vec<(f64, usize)>>()
                };
            let (da, db) = (nearest(&na, b, &nb), nearest(&nb, a, &na));
            for (x, y, cand, dist) in [(a, b, &na, &da), (b, a, &nb, &db)] {
                let innermost = cand
                    .iter()
                    .enumerate()
                    .min_by(|p, q| p.1 .2.total_cmp(&q.1 .2))
                    .map(|(k, _)| k);
                let hit = cand
                    .par_iter()
                    .enumerate()
                    .filter(|(k, (_, _, dr))| {
                        *dr < radius[y] && (dist[*k].0 < reach || Some(*k) == innermost)
                    })
                    .find_map_first(|(_, &(i, p, _))| {
                        let w = winding_number(bodies[y].positions, bodies[y].faces, p);
                        (w.abs() > 0.5).then_some((i, w))
                    });
                if let Some((node, winding)) = hit {
                    return Some(Overlap::Inside {
                        capsule: x,
                        node,
                        other: y,
                        winding,
                    });
                }
            }
            if min_gap > 0.0 {
                let best = na
                    .iter()
                    .zip(&da)
                    .map(|(&(i, _, _), &(dist, j))| (dist, i, j))
                    .fold((f64::INFINITY, 0, 0), |m, v| if v.0 < m.0 { v } else { m });
                if best.0 < min_gap {
                    return Some(Overlap::Gap {
                        capsule: a,
                        node: best.1,
                        other: b,
                        other_node: best.2,
                        distance: best.0,
                    });
                }
            }
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::membrane::Mesh;

    #[test]
    fn winding_number_is_one_inside_and_zero_outside() {
        let m = Mesh::icosphere(4, 3.0, [1.0, 2.0, 3.0]).unwrap();
        let w = |p| winding_number(&m.vertices, &m.faces, p);
        assert!((w([1.0, 2.0, 3.0]) - 1.0).abs() < 1e-9);
        assert!((w([3.5, 2.0, 3.0]) - 1.0).abs() < 1e-9);
        assert!(w([4.5, 2.0, 3.0]).abs() < 1e-9);
        assert!(w([1.0, 20.0, 3.0]).abs() < 1e-9);
    }

    /// A capsule wholly inside another, far from its nodes: caught through the node nearest
    /// the other's centre.
    #[test]
    fn a_capsule_engulfed_by_another_overlaps() {
        let small = Mesh::icosphere(3, 1.0, [10.2, 10.1, 9.9]).unwrap();
        let big = Mesh::icosphere(5, 6.0, [10.0, 10.0, 10.0]).unwrap();
        let bodies = [
            Body {
                positions: &small.vertices,
                faces: &small.faces,
            },
            Body {
                positions: &big.vertices,
                faces: &big.faces,
            },
        ];
        let found = find_overlap(&bodies, [Some(40.0), Some(40.0), None], 0.05);
        assert!(
            matches!(
                found,
                Some(Overlap::Inside {
                    capsule: 0,
                    other: 1,
                    ..
                })
            ),
            "{found:?}"
        );
        let apart = Mesh::icosphere(3, 1.0, [30.2, 10.1, 9.9]).unwrap();
        let bodies = [
            Body {
                positions: &apart.vertices,
                faces: &apart.faces,
            },
            bodies[1],
        ];
        assert_eq!(
            find_overlap(&bodies, [Some(40.0), Some(40.0), None], 0.05),
            None
        );
    }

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
