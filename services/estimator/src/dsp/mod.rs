//! Signal processing the other parts build on: Butterworth filters (coefficients apart from
//! state), polynomials in z⁻¹ with the Bezout equation, power spectral densities, and samples
//! onto a distance grid.
//!
//! [`poly`] stays a namespace of its own (`poly::mul`, `poly::roots`, `poly::bezout`): its
//! functions are named after the operation, not the object.

pub(crate) mod expm;
pub(crate) mod filters;
pub(crate) mod grid;
pub mod poly;
pub(crate) mod psd;

pub use filters::{Biquad, ButterworthLowpass, CascadeState, DcBlocker, LowpassFilter};
pub use grid::DistanceGrid;
pub(crate) use grid::LogGrid;
pub use psd::{
    Detrend, FitWeighting, Spectrum, WelchSettings, Window, fit_gd_n0, fit_gd_n0_weighted,
    periodogram, welch,
};
