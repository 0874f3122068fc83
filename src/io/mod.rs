//! Output: CSV time series, VTK files for ParaView (and a reader of our own membrane files), checkpoints.

pub mod checkpoint;
pub mod csv;
pub mod vtk;
pub mod vtp_read;
