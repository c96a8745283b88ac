//! # roadprof-estimator — the pure estimation core of roadprof
//!
//! No I/O, no IPC, deterministic, allocation-free on the per-sample path. Everything here is in
//! SI units (m, s, N, kg; spatial frequencies in cycles/m) and names carry their unit.
//!
//! - Roads and drives: [`iso8608`] classes, [`road`] spatial ISO 8608 roads, [`speed`] profiles,
//!   [`quarter_car`] simulation (RK4), [`scenario`] the named test drives of the paper;
//!   [`road_ifft`] an independent generator (any waviness, in-class Gd(n0), potholes, bumps,
//!   joints) for the real-world robustness suite.
//! - Models and identification: [`model`], [`poly`] (polynomials, Bezout), [`filters`],
//!   [`qc_identify`] (quarter car against a known road), [`self_calib`] (from the sensors alone),
//!   [`arx`] least-squares identification of eqs. (1)–(2).
//! - Estimation: [`yk_observer`] the paper's Youla–Kučera adaptive observer (eqs. 3–17),
//!   [`paper_classifier`] its roughness estimation and classification (eqs. 20–24), [`psd`],
//!   chained by [`pipeline`].
//! - Scoring: [`metrics`] the paper's classification metrics and road NRMSE; [`iri`] the
//!   International Roughness Index of a profile (Golden Car, TP 46).

pub mod arx;
pub mod drive;
pub mod error;
pub mod filters;
pub mod iri;
pub mod iso8608;
pub mod kalman;
pub mod mass_adapt;
pub mod methods;
pub mod metrics;
pub mod model;
pub mod paper_classifier;
pub mod pipeline;
pub mod poly;
pub mod psd;
pub mod qc_identify;
pub mod quarter_car;
pub mod rng;
pub mod road;
pub mod road_ifft;
pub mod scenario;
pub mod self_calib;
pub mod spatial_classifier;
pub mod speed;
pub mod vehicle;
pub mod yk_observer;

pub use error::{EstimatorError, Result};
pub use iso8608::IsoClass;
