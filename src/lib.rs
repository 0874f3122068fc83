//! capsflow: deformable, viscoelastic capsules in shear flow with the immersed-boundary
//! lattice-Boltzmann method (D3Q19 BGK + Guo forcing, Skalak membranes, standard-linear-solid
//! membrane viscosity).
//!
//! Physics, units and conventions: `docs/design.md` and Guglietta et al. (2023).
//!
//! Most users run it from the command line (`capsflow run CONFIG.toml --out DIR`, see the
//! README). As a library, a run is the fluid ([`solver::FluidSolver`]), the capsules
//! ([`membrane::Capsules`]) and the coupled step that advances both ([`sim::coupled::Coupled`]),
//! all in lattice units. One capsule of radius 4 in a small sheared box, with membrane
//! viscosity through the Maxwell branch:
//!
//! ```
//! use capsflow::fluid::{storage::Precision, ZBoundary};
//! use capsflow::ibm::KernelKind;
//! use capsflow::membrane::{Capsules, MembraneParams, Mesh};
//! use capsflow::sim::coupled::Coupled;
//! use capsflow::solver::new_fluid;
//!
//! let (n, wall) = (20, 0.004); // 20³ lattice, walls moving at ±0.004
//! let walls = ZBoundary::Walls { bottom: [-wall, 0.0, 0.0], top: [wall, 0.0, 0.0] };
//! let mut fluid = new_fluid(Precision::F64, [n; 3], 1.0, walls);
//! fluid.init_couette(2.0 * wall / n as f64);
//! let params = MembraneParams {
//!     mu_m: 0.5,     // membrane viscosity μ_m
//!     e_m: Some(0.2), // Maxwell spring E_M (t_M = μ_m/E_M)
//!     k_v: 0.01,     // volume penalty
//!     ..MembraneParams::skalak(0.004, 0.004) // k_S = k_α
//! };
//! let mut capsules = Capsules::new(params).unwrap();
//! let sphere = capsules.add_template(Mesh::icosphere(6, 4.0, [0.0; 3]).unwrap()).unwrap();
//! let mid = 0.5 * (n as f64 - 1.0);
//! capsules.add_capsule(sphere, [mid; 3]).unwrap();
//! let mut sys = Coupled::new(fluid, capsules, KernelKind::TwoPoint, false);
//! for _ in 0..200 {
//!     sys.step().unwrap(); // membrane forces → spread → fluid → interpolate → move
//! }
//! let shape = sys.capsules.shapes()[0];
//! // sheared: deformed and inclined towards the flow
//! assert!(shape.deformation > 1e-4 && shape.inclination > 0.3);
//! println!("D = {:.4}, θ = {:.3}", shape.deformation, shape.inclination);
//! ```

pub mod analysis;
pub mod bench;
pub mod cli;
pub mod config;
pub mod contact;
pub mod fluid;
#[cfg(feature = "gpu")]
pub mod gpu;
pub mod ibm;
pub mod io;
pub mod lattice;
pub mod membrane;
pub mod parallel;
pub mod placement;
pub mod provenance;
pub mod render;
pub mod sim;
pub mod solver;
pub mod sweep;
pub mod units;
