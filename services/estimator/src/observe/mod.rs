//! Road observers: sensors in, road height out (each implements
//! [`RoadObserver`](crate::pipeline::RoadObserver)).
//!
//! - [`KalmanObserver`]: the noise-robust default, a Kalman filter on the quarter-car state
//!   augmented with the road under a speed-dependent ISO 8608 prior, steady-state gains
//!   tabulated over speed, an optional fixed-lag smoother, and the online sprung-mass estimate
//!   of [`MassAdapter`]; [`WheelRefitObserver`] wraps it to re-identify the wheel (m_us, k_t)
//!   from the drive while it runs.
//! - [`YkObserver`]: the paper's Youla–Kučera adaptive observer, eqs. (3)–(17).
//! - [`AlignedObserver`]: any of them fed through the car's [`SensorAlignment`] (late
//!   channels waited for, the deflection rescaled to the wheel's travel).

pub(crate) mod alignment;
pub(crate) mod gap;
pub(crate) mod kalman;
pub(crate) mod mass_adapt;
pub(crate) mod wheel_refit;
pub(crate) mod yk_observer;

pub use alignment::{
    AlignedObserver, DEFLECTION_SCALE_RANGE, MAX_SENSOR_LAG_SAMPLES, SensorAlignment,
};
pub use kalman::{
    DiscreteModel, KalmanDesign, KalmanObserver, KalmanSettings, RoadPrior, SensorOffsetModel,
    SolutionStore, solve_filter_dare,
};
pub use mass_adapt::{MassAdaptSettings, MassAdapter};
pub use wheel_refit::{WheelRefitObserver, WheelRefitSettings};
pub use yk_observer::{GainLaw, PaperObserverSettings, YkObserver};

/// Larger accelerations than this, m/s² (a hundred g), are a saturated or broken channel, not
/// a reading: the online estimators (sprung mass, the body accelerometer's bias) leave them out.
pub(crate) const MAX_SANE_ACCELERATION_MPS2: f64 = 1e3;
