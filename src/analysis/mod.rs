//! Analysis of the capsule observables (`docs/design.md` §5): the damped-oscillator fit of the
//! transient deformation, capsule averages with error bars, steady values, and the plot of
//! D(t/t*) with its fit (the paper's Fig. 2), the paper's figures from a sweep, and the
//! small-deformation theory of a viscoelastic capsule.

pub mod figures;
pub mod fit;
pub mod frame;
pub mod plot;
pub mod series;
pub mod small_deformation;
pub mod stats;
pub mod summary;
pub mod text;

pub use fit::{
    doubts, fit_transient, fit_transient_with, transient_model, FitError, FitOptions, TransientFit,
};
pub use plot::{
    plot_deformation, plot_deformation_with, DeformationSeries, PlotError, PlotFiles, PlotOptions,
};
pub use series::{read_capsules_csv, CapsuleSeries};
pub use stats::{
    capsule_average, steady_average, steady_value, Average, StatsError, STEADY_BLOCKS,
    STEADY_FRACTION,
};
