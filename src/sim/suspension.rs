//! Many capsules at once (issue 5; the paper's §3 and §4.2, docs/design.md §5): where they start,
//! and the suspension's observables — the particle stress from the stresslets, split into its
//! elastic, viscous and contact parts, the relative viscosity from it and, independently, from
//! the wall shear stress, and the smallest gap between capsules — one row of
//! `suspension.csv` per output time, and their steady values for `summary.json`.
//!
//! Stresses (Batchelor 1970; docs/design.md §5): the stresslet of capsule c is
//! S_c = −Σ_i (x_i − x_c) ⊗ φ_i (symmetrised) over the forces φ_i its nodes exert on the fluid,
//! and the particle stress is Σ^p = Σ_c S_c / V with V = Nx Ny Nz the fluid volume. In simple
//! shear the relative viscosity is μ_r = 1 + Σ^p_xz/(μγ̇). Because the IB capsule's inside is
//! fluid of the same viscosity, the volume-averaged shear stress is exactly μγ̇ + Σ^p_xz, so in
//! steady state μ_r also equals the mean wall shear stress over μγ̇ — two estimates computed
//! from different data (membrane forces vs the walls' momentum exchange). Columns are made
//! dimensionless by μγ̇.

pub use crate::analysis::summary::steady_summary;
use crate::config::{BoundaryZ, Loaded, Packing};
use crate::contact::min_distance;
use crate::membrane::shape::Shape;
use crate::membrane::Mesh;
use crate::placement::{self, PlacementError, Region};
use crate::sim::coupled::{Coupled, Stresslets};
use crate::units::Derived;
use anyhow::{bail, Context, Result};

/// Columns of `suspension.csv`. Stresses are over μγ̇. `sxz_particle` is the paper's particle
/// stress Σ^p = Σ^e + Σ^v (elastic plus viscous, its §4.2); the contact stresslet Σ^c is
/// reported apart (`sxz_contact`). `n1_particle` = (Σ^p_xx − Σ^p_zz)/(μγ̇), `n2_particle` =
/// (Σ^p_zz − Σ^p_yy)/(μγ̇) (x flow, z gradient, y vorticity); `mu_r_stresslet` = 1 + Σ^p_xz/(μγ̇)
/// (the paper's μ_r); `mu_r_contact` = 1 + (Σ^p + Σ^c)_xz/(μγ̇), every force on the fluid, the
/// one to compare with `mu_r_wall` = mean of the two wall shear stresses over μγ̇; `min_gap` = the
/// smallest distance between nodes of different capsules, ∞ when none are closer than
/// [`GAP_CUTOFF`]; `contact_pairs` = node pairs within the contact range δ0; `max_volume_error`
/// = the largest |V/V0 − 1| of any capsule.
pub const SUSPENSION_COLUMNS: [&str; 16] = [
    "step",
    "time",
    "mean_D",
    "mean_theta",
    "sxz_elastic",
    "sxz_viscous",
    "sxz_contact",
    "sxz_particle",
    "n1_particle",
    "n2_particle",
    "mu_r_stresslet",
    "mu_r_wall",
    "min_gap",
    "contact_pairs",
    "max_volume_error",
    "mu_r_contact",
];

/// How far `min_gap` looks (Δx): twice the paper's contact range δ0 = 1.
pub const GAP_CUTOFF: f64 = 2.0;

/// Clearance added between a membrane and the no-go zone near a wall when placing capsules, so
/// that a capsule placed at the edge of the allowed range is not on the edge of the check.
const WALL_MARGIN: f64 = 0.5;

/// Number of capsules, centres of the capsules of a configuration: the `[suspension]`
/// placement, `capsule.centres`, or one capsule at the box centre. `mesh` is the template
/// centred at the origin (its extent keeps the membranes clear of the walls).
pub fn centres(l: &Loaded, mesh: &Mesh, reach: f64) -> Result<Vec<[f64; 3]>> {
    let c = &l.config;
    let cap = c.capsule.as_ref().context("no [capsule] section")?;
    let [nx, ny, nz] = c.domain.size.map(|n| n as f64);
    let Some(s) = &c.suspension else {
        return Ok(if cap.centres.is_empty() {
            vec![[(nx - 1.0) / 2.0, (ny - 1.0) / 2.0, (nz - 1.0) / 2.0]]
        } else {
            cap.centres.clone()
        });
    };
    // The bounding radius keeps any mesh (also a biconcave one) apart and off the walls; the
    // count for φ uses the mesh's own volume.
    let bound = mesh
        .vertices
        .iter()
        .map(|v| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt())
        .fold(0.0, f64::max);
    let volume = mesh.volume();
    let box_volume = nx * ny * nz;
    let walls = c.domain.boundary_z == BoundaryZ::Walls;
    // Membrane nodes must stay in (reach + ½, Nz − 1.5 − reach) (see `capsule_run::build`).
    let z_range = walls.then_some((
        reach + 0.5 + bound + WALL_MARGIN,
        nz - 1.5 - reach - bound - WALL_MARGIN,
    ));
    if let Some((lo, hi)) = z_range {
        if lo > hi {
            bail!(
                "config key `domain.size` ({}): the gap between the walls, {nz}, cannot hold a capsule of bounding radius \
                 {bound:.2} clear of the walls (it needs at least {:.1})",
                l.source.locate("domain.size"),
                2.0 * (bound + reach + 1.0 + WALL_MARGIN)
            );
        }
    }
    let region = Region {
        size: [nx, ny, nz],
        radius: bound,
        gap: s.gap,
        z_range,
    };
    let (n, key) = match (s.volume_fraction, s.count) {
        (Some(phi), _) => (
            (phi * box_volume / volume).round() as usize,
            "suspension.volume_fraction",
        ),
        (None, Some(n)) => (n, "suspension.count"),
        (None, None) => bail!("config key `suspension.volume_fraction`: missing"),
    };
    if n == 0 {
        bail!(
            "config key `{key}` ({}): φ = {:?} is less than one capsule (one capsule is φ = {:.2e})",
            l.source.locate(key),
            s.volume_fraction,
            volume / box_volume
        );
    }
    let placed = match s.packing {
        Packing::Random => placement::random(&region, n, s.seed),
        Packing::Fcc => placement::fcc(&region, n, s.seed),
    };
    placed.map_err(|e| {
        // Report φ with the mesh's volume (the region counts bounding spheres).
        let PlacementError::TooMany {
            requested,
            fits,
            radius,
            gap,
            method,
            hint,
            ..
        } = e;
        let e = PlacementError::TooMany {
            requested,
            fits,
            max_phi: fits as f64 * volume / box_volume,
            radius,
            gap,
            method,
            hint,
        };
        anyhow::anyhow!("config key `{key}` ({}): {e}", l.source.locate(key))
    })
}

/// The suspension-wide row of one output time (see [`SUSPENSION_COLUMNS`]).
pub fn row(
    sys: &Coupled,
    d: &Derived,
    step: u64,
    shapes: &[Shape],
    stresslets: &[Stresslets],
) -> [f64; SUSPENSION_COLUMNS.len()] {
    let n = shapes.len().max(1) as f64;
    let mean_d = shapes.iter().map(|s| s.deformation).sum::<f64>() / n;
    let mean_theta = shapes.iter().map(|s| s.inclination).sum::<f64>() / n;
    let [nx, ny, nz] = sys.grid.size.map(|v| v as f64);
    // Σ^p / (μγ̇): the sum over capsules in capsule order (fixed, thread-independent).
    let scale = 1.0 / (nx * ny * nz * d.dynamic_viscosity * d.shear_rate);
    let mut parts = [[0.0; 6]; 3];
    for s in stresslets {
        for (acc, part) in parts.iter_mut().zip([s.elastic, s.viscous, s.contact]) {
            for k in 0..6 {
                acc[k] += part[k] * scale;
            }
        }
    }
    // the paper's Σ^p = Σ^e + Σ^v; with the contact stresslet, every force on the fluid
    let total: [f64; 6] = std::array::from_fn(|k| parts[0][k] + parts[1][k]);
    let with_contact = total[4] + parts[2][4];
    let (top, bottom) = sys.fluid.wall_shear_stress();
    let mu_r_wall = 0.5 * (top + bottom) / (d.dynamic_viscosity * d.shear_rate);
    let min_gap = min_distance(
        sys.capsules.positions(),
        sys.owners(),
        sys.contact_box(),
        GAP_CUTOFF,
    );
    let max_volume_error = (0..shapes.len())
        .map(|c| {
            let v0 = sys
                .capsules
                .template(sys.capsules.template_of(c))
                .reference
                .volume0;
            (shapes[c].volume / v0 - 1.0).abs()
        })
        .fold(0.0, f64::max);
    [
        step as f64,
        d.time_of(step),
        mean_d,
        mean_theta,
        parts[0][4],
        parts[1][4],
        parts[2][4],
        total[4],
        total[0] - total[2],
        total[2] - total[1],
        1.0 + total[4],
        mu_r_wall,
        min_gap,
        sys.contact_stats.pairs as f64,
        max_volume_error,
        1.0 + with_contact,
    ]
}
