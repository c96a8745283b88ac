//! Discrete-time models exchanged between identification, observers and vehicle files.

use serde::{Deserialize, Serialize};

/// Which measured signal is the output y of the ARX model G_y = z^-d B/A (eq. 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum OutputSignal {
    /// y = z_def + z_us, as on the paper's rig (Section III).
    #[default]
    DeflectionPlusUnsprung,
    /// y = z_s, the sprung-mass position column.
    SprungPosition,
}

impl OutputSignal {
    /// The output value from a measurement.
    pub fn of(self, m: &crate::drive::Measurement) -> f64 {
        match self {
            OutputSignal::DeflectionPlusUnsprung => m.z_def_m + m.z_us_m,
            OutputSignal::SprungPosition => m.z_s_m,
        }
    }
}

/// ARX model G_y(z⁻¹) = z^-d B(z⁻¹)/A(z⁻¹) of eqs. (1)–(2), from the road u = z_r to y.
///
/// `a = [1, a1, …, a_nA]`; `b = [0, b1, …, b_nB]` (coefficients of z⁰…z^-nB, so `b[0]` is 0 as
/// in eq. 2 and the model is strictly proper).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArxModel {
    /// Denominator A, `a[0] = 1`.
    pub a: Vec<f64>,
    /// Numerator B, `b[0] = 0`.
    pub b: Vec<f64>,
    /// Extra integer delay d (samples).
    #[serde(default)]
    pub d: usize,
    /// Sample rate the model is discretised at, Hz.
    pub sample_rate_hz: f64,
    /// Output signal the model was fitted to.
    #[serde(default)]
    pub output: OutputSignal,
    /// Simulation fit on held-out data, % (100·(1 − ‖y − ŷ‖/‖y − ȳ‖)), if known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fit_percent: Option<f64>,
}

impl ArxModel {
    /// nA.
    pub fn n_a(&self) -> usize {
        self.a.len().saturating_sub(1)
    }
    /// nB.
    pub fn n_b(&self) -> usize {
        self.b.len().saturating_sub(1)
    }
    /// Static gain B(1)/A(1).
    pub fn dc_gain(&self) -> f64 {
        self.b.iter().sum::<f64>() / self.a.iter().sum::<f64>()
    }
}
