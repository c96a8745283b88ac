//! # roadprof-estimator — the pure estimation core of roadprof
//!
//! No I/O, no IPC, deterministic, allocation-free on the per-sample path. Everything here is in
//! SI units (m, s, N, kg; spatial frequencies in cycles/m) and names carry their unit.
//!
//! # Layout
//! The folders are the estimator's parts; each shows its public surface at its top (`pub use`),
//! its implementation modules stay inside it:
//!
//! - [`sim`]: roads, speed profiles, quarter-car simulation (RK4) and the named test drives of
//!   the paper, plus an independent road generator for the real-world robustness suite.
//! - [`identify`]: the models the observers need, identified from drives (ARX for the paper's
//!   observer, the physical quarter car with or without the true road).
//! - [`observe`]: road observers — the noise-robust Kalman observer (the default, with online
//!   sprung-mass adaptation) and the paper's Youla–Kučera observer (eqs. 3–17).
//! - [`classify`]: roughness classifiers — the spatial slope-energy classifier (the default,
//!   with its Welch variant) and the paper's classifier (eqs. 20–24).
//! - [`dsp`]: filters, polynomials (Bezout), power spectral densities.
//!
//! At the top stand the crate's own vocabulary, which every part shares, and what ties the parts
//! together:
//!
//! - [`iso8608`] road classes, [`drive`] samples (what the sensors measured, and the truth),
//!   [`vehicle`] descriptions, [`model`] discrete-time models, [`error`].
//! - [`pipeline`]: the observer and classifier traits and their per-sample chain with
//!   look-ahead alignment; [`methods`]: the methods by name, their settings, and their designs
//!   (built once per vehicle and shared by the corners of a car).
//! - [`metrics`]: the paper's classification metrics and road NRMSE; [`ceiling`]: the
//!   information ceiling of the class decision on a road seen over a given length and band;
//!   [`iri`]: the International Roughness Index of a profile (Golden Car, TP 46); [`preview`]:
//!   the front wheels' road on the distance axis, for the rear axle.
//!
//! Dependencies run downwards: `dsp` and the vocabulary are the ground (with `pipeline`'s
//! traits and output types); `sim`, `observe` and `classify` stand on them and not on each
//! other; `identify` stands on `observe` too (self-calibration checks its model by running the
//! Kalman observer); `methods` builds the observers and classifiers, with the ARX model the
//! paper's observer needs. The simulator is used by the other parts' tests only.

pub mod alloc_count;
pub mod ceiling;
pub mod civil;
pub mod classify;
pub mod drive;
pub mod dsp;
pub mod error;
pub mod fnv;
pub mod identify;
pub mod iri;
pub mod iso8608;
pub mod methods;
pub mod metrics;
pub mod model;
pub mod observe;
pub mod pipeline;
pub mod preview;
pub mod sim;
pub mod vehicle;

pub use error::{EstimatorError, Result};
pub use iso8608::IsoClass;
