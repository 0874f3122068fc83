//! Distributed runs (issue 8): the lattice split into blocks of y- and z-slabs over ranks ([`Blocks`]), halo
//! exchange and canonical reductions ([`DistributedFluid`]), over a transport ([`Comm`]): MPI
//! with the cargo feature `mpi` (`mpirun -np K capsflow run ...`), or in-process thread ranks
//! ([`ThreadComm`]) for the tests.
//!
//! A distributed run gives bitwise the results of a serial run, on any number of ranks: every
//! number is computed by the same arithmetic in the same order, only on another rank
//! ([`decomposition`], [`crate::fluid::stats`]). Rank 0 writes the CSV and JSON files and the
//! checkpoints; every rank writes its own piece of each VTK snapshot (rank 0 the masters).
//!
//! Capsules are owned by the rank holding their centroid, with ghost nodes near each slab and
//! migration: that is the distributed body of the coupled step,
//! [`crate::sim::coupled::distributed`], which uses this module's transport and blocks.

pub mod comm;
pub mod fluid;
#[cfg(feature = "mpi")]
pub mod mpi_comm;

/// The split of the lattice into blocks lives with the fluid (the solver trait reports it).
pub use crate::fluid::decomposition;
pub use comm::{agree_signal, is_root, set_world, world, Comm, ThreadComm};
pub use decomposition::{Blocks, Slabs};
pub use fluid::DistributedFluid;

use crate::fluid::storage::Precision;
use crate::fluid::ZBoundary;
use crate::solver::FluidSolver;
use std::sync::Arc;

/// This rank's block of the lattice, in the requested precision, split into `blocks`
/// (`domain.blocks`) or automatically ([`Blocks::new`]).
pub fn distributed_fluid(
    comm: Arc<dyn Comm>,
    p: Precision,
    size: [usize; 3],
    tau: f64,
    boundary: ZBoundary,
    blocks: Option<[usize; 3]>,
) -> Result<Box<dyn FluidSolver>, String> {
    Ok(match p {
        Precision::F64 => Box::new(DistributedFluid::<f64>::new(
            comm, size, tau, boundary, blocks,
        )?),
        Precision::F32 => Box::new(DistributedFluid::<f32>::new(
            comm, size, tau, boundary, blocks,
        )?),
    })
}
