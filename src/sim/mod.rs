//! The run: builds the solver from a configuration, steps it, writes the outputs.

pub mod capsule_run;
pub mod coupled;
pub mod driver;
pub mod fluid_run;
pub mod outputs;
pub mod plan;
pub mod session;
pub mod stability;
pub mod suspension;

pub use crate::solver::{new_fluid, new_fluid_with, FluidSolver};
pub use driver::{Outcome, RunOptions};
pub use fluid_run::{build_fluid, build_fluid_in, build_fluid_on, run_fluid, run_fluid_from};
pub use outputs::*;
