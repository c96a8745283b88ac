//! Online estimation of the sprung mass m_s from the sprung-mass equation, without road truth.
//!
//! # Equation
//! The body's equation of motion holds no road (the convention of [`crate::observe::kalman`]):
//!
//! ```text
//! m_s z̈_s = −k_s z_def − F        ⇔        z̈_s = μ u,   μ = 1/m_s,   u = −(k_s z_def + F)
//! ```
//!
//! u is the total suspension force on the body (spring from the measured deflection with the
//! calibrated k_s, which a payload does not change, plus the measured damper force). The
//! accelerometer is the noisiest channel relative to its signal on smooth roads, so it stays on
//! the left (errors-in-variables: noise in the regressand only adds variance, noise in the
//! regressor biases the slope toward zero). The small noise that u does carry (k_s σ_pos and
//! σ_F) is compensated: E[Σ u_meas²] = Σ u² + W σ_u², so μ̂ = S_yu / (S_uu − W σ_u²).
//!
//! # Estimator
//! Both signals pass the same band-pass (second-order high-pass at half the body frequency,
//! second-order low-pass at twice the wheel-hop frequency, capped below Nyquist): the relation
//! is static, so an identical linear filter on both sides keeps it exact while static offsets
//! (a payload moves the static deflection) and out-of-band noise go. Then scalar least squares
//! with exponential forgetting (time constant `window_s`):
//!
//! ```text
//! S_uu ← λ S_uu + u_f²,  S_yu ← λ S_yu + y_f u_f,  S_yy ← λ S_yy + y_f²,  W ← λ W + 1
//! ```
//!
//! # Safeguards
//! - Adapt only while excited: speed ≥ `min_speed_mps` and S_uu/W ≥ `min_snr` · σ_u² (the
//!   band-passed noise power of u), so the bias compensation stays a small correction.
//! - The estimate the observer uses moves toward the least-squares value by at most
//!   `max_rate_per_s` × m_s,cal per second and never leaves [`min_ratio`, `max_ratio`] × m_s,cal.
//! - Divergence: a least-squares value outside the bounds, non-positive, or a fit whose residual
//!   is far above what the sensor noise explains, for `divergence_s` of excited driving, resets
//!   the estimate to the calibrated value and the sums to zero, and is counted.
//! - A sample with a non-finite or absurd channel is skipped (never fed to the filters).
//!
//! Per sample: a few biquads and multiply-adds, no allocation.
//!
//! [`min_ratio`]: MassAdaptSettings::min_ratio
//! [`max_ratio`]: MassAdaptSettings::max_ratio

use crate::drive::Measurement;
use crate::dsp::filters::Biquad;
use crate::error::{Result, check_range, check_ratio_bounds, check_speed};
use crate::vehicle::{QuarterCarParams, SensorNoise};

/// Settings of the online sprung-mass adaptation, physical units.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MassAdaptSettings {
    /// Adapt m_s online (default true). False keeps the calibrated value.
    pub enabled: bool,
    /// Forgetting time constant of the least-squares sums, s (default 5: long enough to
    /// average the sensor noise of a smooth road, short against a loading change at a stop).
    pub window_s: f64,
    /// Lowest speed at which the sums are updated, m/s (default 2: standing still the body
    /// moves too little, and passengers getting in are not the sprung-mass equation).
    pub min_speed_mps: f64,
    /// Lower bound of the estimate, × the calibrated m_s (default 0.7).
    pub min_ratio: f64,
    /// Upper bound of the estimate, × the calibrated m_s (default 1.6).
    pub max_ratio: f64,
    /// Largest change of the estimate per second, × the calibrated m_s (default 0.05).
    pub max_rate_per_s: f64,
    /// Least band power of the suspension force u over its noise power before adapting
    /// (default 100: the noise bias, compensated anyway, is then at most 1 %).
    pub min_snr: f64,
    /// Excited driving with an implausible least-squares value this long triggers a reset to
    /// the calibrated value, s (default 3).
    pub divergence_s: f64,
    /// Number of 1/m_s points at which the Kalman observer tabulates its transition matrix
    /// between the bounds, interpolated linearly (default 9).
    pub grid_points: usize,
}

impl Default for MassAdaptSettings {
    fn default() -> Self {
        MassAdaptSettings {
            enabled: true,
            window_s: 5.0,
            min_speed_mps: 2.0,
            min_ratio: 0.7,
            max_ratio: 1.6,
            max_rate_per_s: 0.05,
            min_snr: 100.0,
            divergence_s: 3.0,
            grid_points: 9,
        }
    }
}

impl MassAdaptSettings {
    /// Checks every setting, naming the first bad one (prefixed as in the settings file).
    pub fn validate(&self) -> Result<()> {
        check_range(
            "mass_adaptation.window_s",
            self.window_s,
            0.1,
            3600.0,
            "0.1 .. 3600 s",
        )?;
        check_speed("mass_adaptation.min_speed_mps", self.min_speed_mps)?;
        check_ratio_bounds(
            ("mass_adaptation.min_ratio", self.min_ratio),
            ("mass_adaptation.max_ratio", self.max_ratio),
        )?;
        check_range(
            "mass_adaptation.max_rate_per_s",
            self.max_rate_per_s,
            1e-6,
            10.0,
            "1e-6 .. 10 per s",
        )?;
        check_range(
            "mass_adaptation.min_snr",
            self.min_snr,
            1.0,
            1e12,
            "1 .. 1e12",
        )?;
        check_range(
            "mass_adaptation.divergence_s",
            self.divergence_s,
            0.01,
            3600.0,
            "0.01 .. 3600 s",
        )?;
        check_range(
            "mass_adaptation.grid_points",
            self.grid_points as f64,
            2.0,
            200.0,
            "2 .. 200",
        )?;
        Ok(())
    }
}

/// Immutable coefficients of the adaptation (built from settings, car and sample rate).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Coefficients {
    m_cal_kg: f64,
    m_min_kg: f64,
    m_max_kg: f64,
    k_s: f64,
    highpass: Biquad,
    lowpass: Biquad,
    lambda: f64,
    /// Band-passed noise variance of u, N².
    var_u: f64,
    /// Band-passed noise variance of z̈_s, (m/s²)².
    var_y: f64,
    min_snr: f64,
    min_speed_mps: f64,
    /// Largest change per sample, kg.
    step_kg: f64,
    divergence_samples: u32,
    /// Samples after the start (and after a gap in the data) before the sums are updated: the
    /// band-pass's start-up transient.
    warmup_samples: u32,
    /// Least effective number of samples in the sums before a decision.
    min_weight: f64,
}

/// Online sprung-mass estimator (see the module docs). Config and state are kept apart: the
/// coefficients never change after [`MassAdapter::new`].
#[derive(Debug, Clone)]
pub struct MassAdapter {
    c: Coefficients,
    hp_y: [f64; 2],
    lp_y: [f64; 2],
    hp_u: [f64; 2],
    lp_u: [f64; 2],
    s_uu: f64,
    s_yu: f64,
    s_yy: f64,
    weight: f64,
    m_kg: f64,
    raw_kg: f64,
    bad: u32,
    warm: u32,
    resets: u64,
}

/// Noise power of white noise of unit variance after `hp` then `lp` (mean of |H|² over
/// 0..π, i.e. Σ h², by the trapezoidal rule on a fine grid).
fn band_noise_gain(hp: &Biquad, lp: &Biquad) -> f64 {
    let n = 4096;
    let mut s = 0.0;
    for i in 0..=n {
        let w = std::f64::consts::PI * i as f64 / n as f64;
        let p = hp.power(w) * lp.power(w);
        s += if i == 0 || i == n { 0.5 * p } else { p };
    }
    s / n as f64
}

impl MassAdapter {
    /// Builds the estimator for the calibrated car `p`, its sensor noise (already floored by
    /// the caller) and the sample rate.
    pub fn new(
        settings: &MassAdaptSettings,
        p: &QuarterCarParams,
        noise: &SensorNoise,
        sample_rate_hz: f64,
    ) -> Result<MassAdapter> {
        settings.validate()?;
        p.validate()?;
        check_range("sample_rate_hz", sample_rate_hz, 1.0, 1e6, "1 .. 1e6 Hz")?;
        let (f_body, f_wheel) = p.natural_frequencies_hz();
        let f_lo = (0.5 * f_body).clamp(0.05, 0.1 * sample_rate_hz);
        let f_hi = (2.0 * f_wheel).clamp(2.0 * f_lo, 0.4 * sample_rate_hz);
        let q = std::f64::consts::FRAC_1_SQRT_2;
        let highpass = Biquad::highpass(f_lo / sample_rate_hz, q);
        let lowpass = Biquad::lowpass(f_hi / sample_rate_hz, q);
        let g = band_noise_gain(&highpass, &lowpass);
        let ks = p.k_s_n_per_m;
        let var_u = g * ((ks * noise.pos_m).powi(2) + noise.force_n.powi(2));
        let var_y = g * noise.acc_mps2.powi(2);
        let dt = 1.0 / sample_rate_hz;
        let window = settings.window_s * sample_rate_hz;
        let c = Coefficients {
            m_cal_kg: p.m_s_kg,
            m_min_kg: settings.min_ratio * p.m_s_kg,
            m_max_kg: settings.max_ratio * p.m_s_kg,
            k_s: ks,
            highpass,
            lowpass,
            lambda: (-1.0 / window).exp(),
            var_u,
            var_y,
            min_snr: settings.min_snr,
            min_speed_mps: settings.min_speed_mps,
            step_kg: settings.max_rate_per_s * p.m_s_kg * dt,
            divergence_samples: (settings.divergence_s * sample_rate_hz).round().max(1.0) as u32,
            warmup_samples: (4.0 / f_lo * sample_rate_hz).round() as u32,
            min_weight: 0.5 * window,
        };
        Ok(MassAdapter {
            c,
            hp_y: [0.0; 2],
            lp_y: [0.0; 2],
            hp_u: [0.0; 2],
            lp_u: [0.0; 2],
            s_uu: 0.0,
            s_yu: 0.0,
            s_yy: 0.0,
            weight: 0.0,
            m_kg: p.m_s_kg,
            raw_kg: p.m_s_kg,
            bad: 0,
            warm: 0,
            resets: 0,
        })
    }

    /// The sprung mass the observer should use now, kg (always within the bounds).
    pub fn m_s_kg(&self) -> f64 {
        self.m_kg
    }

    /// The latest least-squares value, kg (before bounds and rate limit; the calibrated value
    /// until the first decision), for diagnosis.
    pub fn raw_m_s_kg(&self) -> f64 {
        self.raw_kg
    }

    /// The calibrated sprung mass, kg.
    pub fn calibrated_m_s_kg(&self) -> f64 {
        self.c.m_cal_kg
    }

    /// The bounds of the estimate, kg.
    pub fn bounds_kg(&self) -> (f64, f64) {
        (self.c.m_min_kg, self.c.m_max_kg)
    }

    /// Times the estimate was reset to the calibrated value on divergence.
    pub fn resets(&self) -> u64 {
        self.resets
    }

    fn clear_sums(&mut self) {
        self.s_uu = 0.0;
        self.s_yu = 0.0;
        self.s_yy = 0.0;
        self.weight = 0.0;
        self.bad = 0;
    }

    fn restart_filters(&mut self) {
        self.hp_y = [0.0; 2];
        self.lp_y = [0.0; 2];
        self.hp_u = [0.0; 2];
        self.lp_u = [0.0; 2];
        self.warm = 0;
    }

    /// Processes one sample. Returns true when the estimate changed.
    pub fn update(&mut self, m: &Measurement) -> bool {
        let c = self.c;
        // Absurd values (a saturated or broken channel) are gaps, not data: fed to the filters
        // they would ring for seconds.
        let sane = m.zdd_s_mps2.abs() < super::MAX_SANE_ACCELERATION_MPS2
            && m.z_def_m.abs() < 10.0
            && m.f_damper_n.abs() < 1e7;
        if !(sane && m.v_mps.is_finite()) {
            if self.warm > 0 {
                self.restart_filters();
            }
            return false;
        }
        // m_s z̈_s = −k_s z_def − F: y = μ u.
        let u = -(c.k_s * m.z_def_m + m.f_damper_n);
        let y = m.zdd_s_mps2;
        let yf = c
            .lowpass
            .process(&mut self.lp_y, c.highpass.process(&mut self.hp_y, y));
        let uf = c
            .lowpass
            .process(&mut self.lp_u, c.highpass.process(&mut self.hp_u, u));
        if self.warm < c.warmup_samples {
            self.warm += 1;
            return false;
        }
        if m.v_mps.abs() < c.min_speed_mps {
            return false;
        }
        self.s_uu = c.lambda * self.s_uu + uf * uf;
        self.s_yu = c.lambda * self.s_yu + yf * uf;
        self.s_yy = c.lambda * self.s_yy + yf * yf;
        self.weight = c.lambda * self.weight + 1.0;
        if self.weight < c.min_weight {
            return false;
        }
        let noise_uu = self.weight * c.var_u;
        // Excitation: the suspension force must stand well above its noise; the absolute floor
        // keeps noise-free data (σ = 0) from adapting on nothing.
        if self.s_uu < (c.min_snr * noise_uu).max(self.weight * 1e-12) {
            return false;
        }
        let mu = self.s_yu / (self.s_uu - noise_uu);
        let sse = (self.s_yy - 2.0 * mu * self.s_yu + mu * mu * self.s_uu).max(0.0);
        let sse_noise = self.weight * (c.var_y + mu * mu * c.var_u);
        // The equation must explain most of the body's acceleration, or the residual must be
        // no more than the sensor noise explains (on smooth roads the accelerometer noise is
        // a large part of S_yy).
        let fits = sse <= 0.5 * self.s_yy || sse <= 4.0 * sse_noise;
        let raw = if mu > 0.0 && mu.is_finite() {
            1.0 / mu
        } else {
            f64::INFINITY
        };
        self.raw_kg = if raw.is_finite() {
            raw
        } else {
            c.m_max_kg * 10.0
        };
        let plausible = fits && raw >= c.m_min_kg && raw <= c.m_max_kg;
        if !plausible {
            self.bad += 1;
            if self.bad >= c.divergence_samples {
                self.resets += 1;
                self.clear_sums();
                let changed = self.m_kg != c.m_cal_kg;
                self.m_kg = c.m_cal_kg;
                return changed;
            }
            return false;
        }
        self.bad = 0;
        let target = raw.clamp(c.m_min_kg, c.m_max_kg);
        let next = (self.m_kg + (target - self.m_kg).clamp(-c.step_kg, c.step_kg))
            .clamp(c.m_min_kg, c.m_max_kg);
        let changed = next != self.m_kg;
        self.m_kg = next;
        changed
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::quarter_car::{SimulationOptions, simulate};
    use crate::sim::scenario::build_scenario;
    use crate::vehicle::VehicleConfig;

    fn drive(truth: &QuarterCarParams, scenario: &str, seed: u64) -> Vec<Measurement> {
        let v = VehicleConfig::preset("sedan").unwrap();
        let spec = build_scenario(scenario, &v, seed).unwrap();
        let opts = SimulationOptions::noisy(SensorNoise::REALISTIC, seed + 50);
        simulate(&spec, truth, &opts, None)
            .unwrap()
            .samples
            .into_iter()
            .map(|s| s.m)
            .collect()
    }

    fn adapter(p: &QuarterCarParams) -> MassAdapter {
        MassAdapter::new(
            &MassAdaptSettings::default(),
            p,
            &SensorNoise::REALISTIC,
            200.0,
        )
        .unwrap()
    }

    #[test]
    fn least_squares_value_is_unbiased_under_sensor_noise() {
        let cal = VehicleConfig::preset("sedan").unwrap().quarter_car;
        for factor in [0.9, 1.0, 1.35] {
            let mut truth = cal.clone();
            truth.m_s_kg *= factor;
            let mut a = adapter(&cal);
            for m in drive(&truth, "random-iso", 3).iter().take(12_000) {
                a.update(m);
            }
            let rel = a.raw_m_s_kg() / truth.m_s_kg - 1.0;
            assert!(
                rel.abs() < 0.02,
                "×{factor}: raw off by {:.2} %",
                100.0 * rel
            );
            assert_eq!(a.resets(), 0);
        }
    }

    #[test]
    fn garbage_force_never_leaves_the_bounds_and_resets_are_counted() {
        let cal = VehicleConfig::preset("sedan").unwrap().quarter_car;
        let samples = drive(&cal, "random-iso", 5);
        for garbage in ["x10", "zero", "nan", "noise"] {
            let mut a = adapter(&cal);
            let (lo, hi) = a.bounds_kg();
            let mut state = 12345u64;
            for m in samples.iter().take(12_000) {
                let mut m = *m;
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let r = (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
                m.f_damper_n = match garbage {
                    "x10" => 10.0 * m.f_damper_n,
                    "zero" => 0.0,
                    "nan" => f64::NAN,
                    _ => 2000.0 * r,
                };
                a.update(&m);
                assert!(a.m_s_kg() >= lo && a.m_s_kg() <= hi, "{garbage}");
                assert!(a.m_s_kg().is_finite());
            }
            match garbage {
                // A missing channel is no data: nothing to adapt on, nothing to reset.
                "nan" => {
                    assert_eq!(a.m_s_kg(), cal.m_s_kg);
                    assert_eq!(a.resets(), 0);
                }
                _ => assert!(a.resets() >= 1, "{garbage}: no reset"),
            }
        }
    }

    #[test]
    fn settings_are_validated_by_name() {
        let s = MassAdaptSettings {
            min_ratio: 1.5,
            ..MassAdaptSettings::default()
        };
        match s.validate() {
            Err(crate::EstimatorError::OutOfRange { name, .. }) => {
                assert_eq!(name, "mass_adaptation.min_ratio")
            }
            other => panic!("{other:?}"),
        }
    }
}
