//! capsflow: deformable, viscoelastic capsules in shear flow with the immersed-boundary
//! lattice-Boltzmann method (D3Q19 BGK + Guo forcing, Skalak membranes, standard-linear-solid
//! membrane viscosity).
//!
//! Physics, units and conventions: `docs/design.md` and Guglietta et al. (2023).

pub mod analysis;
pub mod bench;
pub mod cli;
pub mod config;
pub mod contact;
pub mod fluid;
pub mod ibm;
pub mod io;
pub mod lattice;
pub mod membrane;
pub mod parallel;
pub mod placement;
pub mod provenance;
pub mod render;
pub mod sim;
pub mod sweep;
pub mod units;
