//! The serial body of the coupled step: the whole lattice and every capsule in one process
//! (threads within it). Each phase of [`super::Coupled::step`] works on all nodes at once.

use super::{Phases, State};
use crate::contact::contact_forces;
use crate::ibm::WallError;

/// Every capsule, the whole lattice, one process.
pub struct Serial;

impl Phases for Serial {
    fn begin(&mut self, s: &mut State) -> Result<f64, WallError> {
        s.check_inside()?;
        Ok(0.0)
    }

    fn membrane_forces(&mut self, s: &mut State) {
        s.capsules.compute_forces(1.0);
    }

    fn contact(&mut self, s: &mut State) -> f64 {
        s.contact_stats = contact_forces(
            s.capsules.positions(),
            &s.owner,
            &s.contact_box,
            &s.contact,
            &mut s.contact_forces,
        );
        s.sum_forces();
        0.0
    }

    fn spread(&mut self, s: &mut State) {
        s.fluid.spread(
            &mut s.spread_buffers,
            &s.grid,
            s.kernel,
            s.capsules.positions(),
            &s.forces,
        );
    }

    fn interpolate(&mut self, s: &mut State) -> f64 {
        s.fluid
            .interpolate(&s.grid, s.kernel, s.capsules.positions(), &mut s.velocities);
        0.0
    }
}
