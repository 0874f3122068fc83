//! The serial body of the coupled step: the whole lattice and every capsule in one process
//! (threads within it). Each phase of [`super::Coupled::step`] works on all nodes at once.

use super::{Phases, State};
use crate::ibm::{FusedSpread, WallError};

/// Every capsule, the whole lattice, one process.
pub struct Serial;

/// Whether the spreading goes into the fluid step ([`State::fused_spreading`], where the
/// lattice allows it): the same answer in [`Phases::spread`] and [`Phases::fluid`].
fn fused(s: &State) -> bool {
    s.fused_spreading && FusedSpread::applies(&s.grid)
}

impl Phases for Serial {
    fn begin(&mut self, s: &mut State) -> Result<f64, WallError> {
        s.check_inside()?;
        Ok(0.0)
    }

    fn membrane_forces(&mut self, s: &mut State) {
        s.capsules.compute_forces(1.0);
    }

    fn contact(&mut self, s: &mut State) -> f64 {
        s.contact_stats = s.contact_list.forces(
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
        if fused(s) {
            // only the buckets and the rows they reach: the forces go in during the sweep
            FusedSpread::prepare(
                &mut s.spread_buffers,
                &s.grid,
                s.kernel,
                s.capsules.positions(),
                &s.forces,
                s.fluid.force_field(),
            );
        } else {
            s.fluid.spread(
                &mut s.spread_buffers,
                &s.grid,
                s.kernel,
                s.capsules.positions(),
                &s.forces,
            );
        }
    }

    fn fluid(&mut self, s: &mut State) {
        if fused(s) {
            let rows = FusedSpread::view(&s.spread_buffers, &s.grid, s.kernel);
            s.fluid.step_filling(&rows);
        } else {
            s.fluid.step();
        }
    }

    fn interpolate(&mut self, s: &mut State) -> f64 {
        s.fluid
            .interpolate(&s.grid, s.kernel, s.capsules.positions(), &mut s.velocities);
        0.0
    }
}
