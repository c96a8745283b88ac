//! Identification: the models the observers need, from recorded drives.
//!
//! - [`identify_arx`]: least-squares ARX identification of G_y = z^-d B/A (the paper's eqs. 1–2,
//!   Section III) for the paper's observer, with [`arx_from_quarter_car`] the exact
//!   discretisation of a physical quarter car when no identified model is at hand.
//! - [`identify_quarter_car`]: the physical quarter car and the sensor noise from a calibration
//!   drive with the true road (`roadprof identify`), for the Kalman observer.
//! - [`self_calibrate`]: the same from the sensor columns of an ordinary drive on an unknown
//!   road (`roadprof identify` without `z_r_true`).

pub(crate) mod arx;
pub(crate) mod qc_identify;
pub(crate) mod self_calib;

pub use arx::{
    ArxFit, ArxSettings, Prefilter, arx_from_quarter_car, fit_percent, identify_arx,
    max_pole_modulus, model_poles, paper_fig4_model, simulate_arx,
};
pub use qc_identify::{EquationFit, QuarterCarIdentification, identify_quarter_car};
pub use self_calib::{
    ParamEstimate, Refusal, SelfCalibError, SelfCalibSettings, SelfCalibration, kalman_road,
    self_calibrate, self_calibrate_pooled,
};
