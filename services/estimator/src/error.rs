//! Error type of the estimation core.

use thiserror::Error;

/// Everything the estimation core can refuse. Variants name the offending parameter so the
/// caller (CLI, service, HTTP edge) can report it without guessing.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum EstimatorError {
    /// A setting or parameter lies outside its documented range.
    #[error("{name} = {value} is out of range: {expected}")]
    OutOfRange {
        /// Parameter name as the user writes it (`lambda`, `n_q`, `m_s_kg`, ...).
        name: &'static str,
        /// The rejected value.
        value: f64,
        /// What would have been accepted, in words (`0 < lambda <= 1`).
        expected: &'static str,
    },
    /// An identified or supplied model is unstable (a pole on or outside the unit circle).
    #[error("unstable model: pole at |z| = {max_pole_modulus:.4} ({detail})")]
    UnstableModel {
        /// Largest pole modulus found.
        max_pole_modulus: f64,
        /// Where the model came from / what to do.
        detail: String,
    },
    /// Not enough usable data for the requested computation.
    #[error("not enough data: {0}")]
    NotEnoughData(String),
    /// A numerical step failed (singular matrix, no Bezout solution, ...).
    #[error("numerical failure: {0}")]
    Numerical(String),
    /// One sample of an input series is unusable (not a finite number); `index` counts from 0.
    #[error("{name}[{index}] = {value} is not a finite number")]
    BadSample {
        /// Series name (`z_m`, ...).
        name: &'static str,
        /// Position of the sample in the series, from 0.
        index: u64,
        /// The rejected value.
        value: f64,
    },
    /// A name (scenario, vehicle preset, method) is not known; lists the valid ones.
    #[error("unknown {kind} '{name}'; valid: {valid}")]
    UnknownName {
        /// What kind of name (`scenario`, `vehicle`, `observer`, `classifier`).
        kind: &'static str,
        /// The name given.
        name: String,
        /// Comma-separated valid names.
        valid: String,
    },
}

/// Result alias of the estimation core.
pub type Result<T> = std::result::Result<T, EstimatorError>;

/// Checks a speed setting: finite, 0 … 100 m/s (360 km/h), naming the parameter on failure.
pub fn check_speed(name: &'static str, value: f64) -> Result<f64> {
    check_range(name, value, 0.0, 100.0, "0 .. 100 m/s")
}

/// Checks `lo <= value <= hi` (and finiteness), naming the parameter on failure.
pub fn check_range(
    name: &'static str,
    value: f64,
    lo: f64,
    hi: f64,
    expected: &'static str,
) -> Result<f64> {
    if value.is_finite() && value >= lo && value <= hi {
        Ok(value)
    } else {
        Err(EstimatorError::OutOfRange {
            name,
            value,
            expected,
        })
    }
}

/// Checks the bounds of an online estimate relative to its calibrated value: the lower one in
/// 0.1 ..= 1, the upper one in 1 ..= 10 (the names are the settings', e.g.
/// `mass_adaptation.min_ratio`).
pub fn check_ratio_bounds(
    (min_name, min_ratio): (&'static str, f64),
    (max_name, max_ratio): (&'static str, f64),
) -> Result<()> {
    check_range(min_name, min_ratio, 0.1, 1.0, "0.1 .. 1")?;
    check_range(max_name, max_ratio, 1.0, 10.0, "1 .. 10")?;
    Ok(())
}
