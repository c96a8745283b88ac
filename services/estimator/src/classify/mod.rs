//! Roughness classifiers: road estimates in, ISO 8608 level, waviness and class out (each
//! implements [`RoughnessClassifier`](crate::pipeline::RoughnessClassifier)).
//!
//! - [`SpatialClassifier`]: the default, speed-independent: the road estimate resampled onto a
//!   distance grid, octave slope energies, a joint fit of Gd(n0) and waviness, change detection
//!   and short events (potholes, bumps, joints); [`SpatialMode::Welch`] is the classic Welch-PSD
//!   variant.
//! - [`PaperClassifier`]: the paper's roughness estimation and classification, eqs. (18)–(24)
//!   and Table II.
//! - [`Segmenter`]: a corner's estimates summarised per stretch of road (class, Gd(n0),
//!   waviness, IRI, events per 100 m).

pub(crate) mod paper_classifier;
pub(crate) mod segments;
pub(crate) mod spatial_classifier;

pub use paper_classifier::{
    PaperClassifier, PaperClassifierSettings, TABLE_II, TableIIRow, ThresholdForm,
    classify_literal, consistent_band_m2_per_hz, eq24_threshold_m2_per_hz, gd_n0_from_psd,
    literal_band_m2_per_hz,
};
pub use segments::{IRI_GRID_M, MAX_INVALID_FRACTION, Odometer, RoadSegment, Segmenter, Track};
pub use spatial_classifier::{
    SMOOTHED_LOOKAHEAD_S, SpatialClassifier, SpatialClassifierSettings, SpatialDesign, SpatialMode,
};
