//! Capsule membranes: mesh, reference geometry, elastic and viscous laws, volume penalty.
//!
//! Physics and conventions: docs/design.md §1 (modulus convention: Krüger's k_S = 3 G_s) and §3;
//! Guglietta et al. (2023) §2.2. Module map:
//!
//! * [`mesh`]: [`Mesh`], geodesic icosphere, validation ([`MeshError`]); [`mesh_io`]: OFF, OBJ,
//!   STL, PLY readers, OFF/OBJ writers.
//! * [`reference`](mod@reference): per-face A0 and ∇₀N_i, V0, A0 of the mesh as given.
//! * [`law`]: the [`ElasticLaw`] trait, face kinematics (F, C, invariants) and the one routine
//!   P → nodal forces; laws in [`skalak`] and [`neo_hookean`].
//! * [`maxwell_viscosity`]: the standard-linear-solid membrane viscosity (Maxwell branch).
//! * [`self_mobility`]: the semi-implicit node move of the membrane viscosity.
//! * [`face_mode`]: how much the viscous tension alternates between faces (failure diagnosis).
//! * [`volume`]: volume and global-area penalties.
//! * [`capsules`]: all capsules in flat arrays and the parallel, deterministic force pass.
//! * [`bench`](mod@bench): timing of the force pass and the shape analysis.
//! * [`tensor`]: the small 2×2 / 3×2 tensors used per face.

pub mod bench;
pub mod bending;
pub mod capsules;
pub mod face_mode;
pub mod force_pass;
pub mod hinge_viscosity;
pub mod law;
pub mod maxwell_viscosity;
pub mod mesh;
pub mod mesh_io;
pub mod neo_hookean;
pub mod params;
pub mod reference;
pub mod self_mobility;
pub mod shape;
pub mod skalak;
pub mod tensor;
pub mod volume;

pub use capsules::{CapsulePart, Capsules, Template};
pub use force_pass::{
    capsule_energy, capsule_face_fields, capsule_forces, CapsuleStats, FaceField,
};
pub use law::{pk1_to_nodal_forces, ElasticLaw, Law, LawResponse};
pub use maxwell_viscosity::{MaxwellState, Viscosity};
pub use mesh::{Mesh, MeshError};
pub use neo_hookean::NeoHookean;
pub use params::{ForcePrecision, LawKind, MembraneError, MembraneParams, Model};
pub use reference::{FaceRef, Reference};
pub use skalak::Skalak;
pub use tensor::{Mat32, Sym2};
