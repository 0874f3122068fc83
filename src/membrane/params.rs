//! The membrane's parameters (docs/design.md §1 and §3): what a user or `units.rs` gives
//! ([`MembraneParams`], moduli in lattice units, checked with errors that name the field) and
//! the resolved model the force pass reads ([`Model`]).

use super::bending::dihedral_modulus;
use super::law::Law;
use super::maxwell_viscosity::{StateError, Viscosity};
use super::mesh::MeshError;
use super::neo_hookean::NeoHookean;
use super::skalak::Skalak;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Which hyperelastic law.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum LawKind {
    /// [`Skalak`] with k_S and k_α.
    #[default]
    Skalak,
    /// [`NeoHookean`] with k_S (k_α unused).
    NeoHookean,
}

/// The arithmetic of the per-face mathematics of the force pass (`[capsule] force_precision`).
/// Node positions, nodal forces, the per-capsule sums and the Maxwell states are f64 in both.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ForcePrecision {
    /// f64, `LANES` faces at a time (bitwise the reference results).
    #[default]
    F64,
    /// f32, `LANES32` faces at a time, from corner positions taken relative to the face's
    /// first corner in f64 ([`super::force_pass`]); forces agree with f64 to ~1e-6 relative.
    F32,
}

/// Membrane parameters in absolute lattice units (a units module derives them from Ca, C, Bq…).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MembraneParams {
    /// Elastic law.
    pub law: LawKind,
    /// Shear modulus k_S (Krüger convention, docs/design.md §1).
    pub k_s: f64,
    /// Area-dilatation modulus k_α (Skalak only).
    pub k_alpha: f64,
    /// Membrane viscosity μ_m (0: none).
    pub mu_m: f64,
    /// Maxwell spring E_M; `None`: Kelvin–Voigt limit (t_M = 0).
    pub e_m: Option<f64>,
    /// Volume modulus k_V (0: no volume penalty).
    pub k_v: f64,
    /// Global-area modulus k_A (0, the default: off).
    pub k_area: f64,
    /// Helfrich bending modulus κ (energy units; 0, the default and the paper's: none),
    /// through the dihedral-angle model of [`super::bending`].
    #[serde(default)]
    pub kappa: f64,
    /// The node-scale bending viscosity c ([`super::hinge_viscosity`]): each hinge resists the
    /// rate of its dihedral angle with the dashpot 2√3 c μ_m ℓ_e² (0: none). Acts only with
    /// membrane viscosity.
    #[serde(default)]
    pub hinge_viscosity: f64,
    /// Arithmetic of the face kernel (f64, the default, or f32).
    #[serde(default)]
    pub force_precision: ForcePrecision,
}

impl MembraneParams {
    /// Skalak membrane, no viscosity, no penalties.
    pub fn skalak(k_s: f64, k_alpha: f64) -> Self {
        MembraneParams {
            law: LawKind::Skalak,
            k_s,
            k_alpha,
            mu_m: 0.0,
            e_m: None,
            k_v: 0.0,
            k_area: 0.0,
            kappa: 0.0,
            hinge_viscosity: 0.0,
            force_precision: ForcePrecision::F64,
        }
    }
    /// Neo-Hookean membrane, no viscosity, no penalties.
    pub fn neo_hookean(k_s: f64) -> Self {
        MembraneParams {
            law: LawKind::NeoHookean,
            ..Self::skalak(k_s, 0.0)
        }
    }
    /// Checks every value is finite and non-negative, k_S > 0, E_M > 0 when given.
    pub fn validate(&self) -> Result<(), MembraneError> {
        let bad = |name: &'static str, v: f64| MembraneError::Parameter { name, value: v };
        if !(self.k_s.is_finite() && self.k_s > 0.0) {
            return Err(bad("k_s", self.k_s));
        }
        for (name, v) in [
            ("k_alpha", self.k_alpha),
            ("mu_m", self.mu_m),
            ("k_v", self.k_v),
            ("k_area", self.k_area),
            ("kappa", self.kappa),
            ("hinge_viscosity", self.hinge_viscosity),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(name, v));
            }
        }
        if let Some(e) = self.e_m {
            if !(e.is_finite() && e > 0.0) {
                return Err(bad("e_m", e));
            }
        }
        Ok(())
    }
}

/// Errors of the capsule container.
#[derive(Debug, Error)]
pub enum MembraneError {
    /// A parameter is out of range.
    #[error("membrane parameter {name} = {value} is invalid (must be finite, >= 0; k_s, e_m > 0)")]
    Parameter {
        /// Its name.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// Invalid mesh.
    #[error(transparent)]
    Mesh(#[from] MeshError),
    /// Unknown template index.
    #[error("no mesh template {0}")]
    NoTemplate(usize),
    /// Wrong number of node positions for a capsule.
    #[error("capsule positions have {got} nodes, the template has {expected}")]
    NodeCount {
        /// Given.
        got: usize,
        /// Expected.
        expected: usize,
    },
    /// Bad checkpoint data.
    #[error(transparent)]
    State(#[from] StateError),
    /// Bad hinge states of the bending viscosity in a checkpoint.
    #[error("hinge state has {got} values, expected {expected} (2 finite values per hinge)")]
    HingeState {
        /// Values given.
        got: usize,
        /// Values expected.
        expected: usize,
    },
}

/// The per-capsule physics: law, viscosity and penalties, built from [`MembraneParams`].
#[derive(Clone, Debug)]
pub struct Model {
    /// Hyperelastic law.
    pub law: Law,
    /// Maxwell branch.
    pub viscosity: Viscosity,
    /// Volume modulus k_V.
    pub k_v: f64,
    /// Global-area modulus k_A.
    pub k_area: f64,
    /// Dihedral modulus k_b = 2√3 κ ([`super::bending`]); 0: no bending.
    pub k_b: f64,
    /// Node-scale bending viscosity c ([`super::hinge_viscosity`]); 0: none.
    pub hinge_c: f64,
    /// Arithmetic of the face kernel.
    pub precision: ForcePrecision,
}

impl Model {
    /// The model of `p` (not validated; see [`MembraneParams::validate`]).
    pub fn new(p: &MembraneParams) -> Self {
        let law = match p.law {
            LawKind::Skalak => Law::Skalak(Skalak {
                k_s: p.k_s,
                k_alpha: p.k_alpha,
            }),
            LawKind::NeoHookean => Law::NeoHookean(NeoHookean { k_s: p.k_s }),
        };
        Model {
            law,
            viscosity: Viscosity {
                mu_m: p.mu_m,
                e_m: p.e_m,
            },
            k_v: p.k_v,
            k_area: p.k_area,
            k_b: dihedral_modulus(p.kappa),
            hinge_c: if p.mu_m > 0.0 { p.hinge_viscosity } else { 0.0 },
            precision: p.force_precision,
        }
    }
}
