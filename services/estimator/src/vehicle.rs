//! Vehicle descriptions: quarter-car parameters, presets, and the vehicle file that
//! `roadprof identify` writes and replay/evaluate read.

use serde::{Deserialize, Serialize};

use crate::error::{EstimatorError, Result, check_range};
use crate::model::ArxModel;
use crate::observe::SensorAlignment;

/// Physical quarter-car parameters (two masses, suspension spring, tyre spring, damper).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QuarterCarParams {
    /// Sprung mass (a quarter of the body), kg.
    pub m_s_kg: f64,
    /// Unsprung mass (wheel, hub, brake), kg.
    pub m_us_kg: f64,
    /// Suspension spring stiffness, N/m.
    pub k_s_n_per_m: f64,
    /// Tyre vertical stiffness, N/m.
    pub k_t_n_per_m: f64,
    /// Nominal (passive / medium) damping coefficient, N·s/m.
    pub c_nominal_ns_per_m: f64,
    /// Damping levels the semi-active damper can take, low to high, N·s/m.
    #[serde(default)]
    pub damping_levels_ns_per_m: Vec<f64>,
}

impl QuarterCarParams {
    /// A quarter car with one damping coefficient and no semi-active levels (what an
    /// identification finds: the levels come from the damper's data, not the drive).
    pub fn fixed_damping(m_s_kg: f64, m_us_kg: f64, k_s: f64, k_t: f64, c: f64) -> Self {
        QuarterCarParams {
            m_s_kg,
            m_us_kg,
            k_s_n_per_m: k_s,
            k_t_n_per_m: k_t,
            c_nominal_ns_per_m: c,
            damping_levels_ns_per_m: Vec::new(),
        }
    }

    /// Checks every parameter is physical; names the first that is not.
    pub fn validate(&self) -> Result<()> {
        check_range("m_s_kg", self.m_s_kg, 1e-3, 1e5, "0.001 kg .. 100 t")?;
        check_range("m_us_kg", self.m_us_kg, 1e-4, 1e4, "0.0001 kg .. 10 t")?;
        check_range("k_s_n_per_m", self.k_s_n_per_m, 1e-1, 1e8, "0.1 .. 1e8 N/m")?;
        check_range("k_t_n_per_m", self.k_t_n_per_m, 1e-1, 1e9, "0.1 .. 1e9 N/m")?;
        check_range(
            "c_nominal_ns_per_m",
            self.c_nominal_ns_per_m,
            0.0,
            1e7,
            "0 .. 1e7 N·s/m",
        )?;
        for &c in &self.damping_levels_ns_per_m {
            check_range("damping_levels_ns_per_m", c, 0.0, 1e7, "0 .. 1e7 N·s/m")?;
        }
        Ok(())
    }

    /// Undamped natural frequencies (body, wheel) of the two-mass system, Hz.
    pub fn natural_frequencies_hz(&self) -> (f64, f64) {
        // Eigenvalues of M⁻¹K for K = [[ks, -ks], [-ks, ks+kt]].
        let a = self.k_s_n_per_m / self.m_s_kg;
        let b = (self.k_s_n_per_m + self.k_t_n_per_m) / self.m_us_kg;
        let c = self.k_s_n_per_m * self.k_t_n_per_m / (self.m_s_kg * self.m_us_kg);
        let s = a + b;
        let disc = (s * s / 4.0 - c).max(0.0).sqrt();
        let w1 = (s / 2.0 - disc).max(0.0).sqrt();
        let w2 = (s / 2.0 + disc).sqrt();
        let tau = std::f64::consts::TAU;
        (w1 / tau, w2 / tau)
    }
}

/// Standard deviation of white sensor noise per sample, per channel kind.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct SensorNoise {
    /// On each position channel (z_s, z_us, z_def), m.
    pub pos_m: f64,
    /// On each acceleration channel (zdd_s, zdd_us), m/s².
    pub acc_mps2: f64,
    /// On the damper force, N.
    pub force_n: f64,
}

impl SensorNoise {
    /// No noise.
    pub const NONE: SensorNoise = SensorNoise {
        pos_m: 0.0,
        acc_mps2: 0.0,
        force_n: 0.0,
    };
    /// The "realistic" noise of the team's measurements: 0.1 mm, 0.02 m/s², 2 N.
    pub const REALISTIC: SensorNoise = SensorNoise {
        pos_m: 1e-4,
        acc_mps2: 0.02,
        force_n: 2.0,
    };

    /// Checks every level is finite and non-negative.
    pub fn validate(&self) -> Result<()> {
        check_range("noise.pos_m", self.pos_m, 0.0, 1.0, "0 .. 1 m")?;
        check_range("noise.acc_mps2", self.acc_mps2, 0.0, 100.0, "0 .. 100 m/s²")?;
        check_range("noise.force_n", self.force_n, 0.0, 1e5, "0 .. 1e5 N")?;
        Ok(())
    }

    /// This noise scaled by `k`.
    pub fn scaled(&self, k: f64) -> SensorNoise {
        SensorNoise {
            pos_m: self.pos_m * k,
            acc_mps2: self.acc_mps2 * k,
            force_n: self.force_n * k,
        }
    }
}

/// Everything roadprof knows about one car: the vehicle TOML file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleConfig {
    /// Name (preset name, or what the user calls the car).
    pub name: String,
    /// Sensor sample rate, Hz.
    #[serde(default = "default_rate")]
    pub sample_rate_hz: f64,
    /// Geometric scale of the roads this car drives relative to full-size roads (0.2 for the
    /// paper's 1:5 rig car). Heights and lengths are scaled; the classifier undoes it.
    #[serde(default = "one")]
    pub road_scale: f64,
    /// Physical parameters (nominal or identified).
    pub quarter_car: QuarterCarParams,
    /// Sensor noise levels (nominal or identified).
    #[serde(default)]
    pub noise: SensorNoise,
    /// ARX model of eqs. (1)–(2) for the paper's observer, when identified.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arx: Option<ArxModel>,
    /// Distance from the front to the rear axle, m (the rear wheels meet the front's road this
    /// far behind).
    #[serde(default = "default_wheelbase")]
    pub wheelbase_m: f64,
    /// Distance between the left and right wheels of an axle, m.
    #[serde(default = "default_track")]
    pub track_m: f64,
    /// How the recorded channels depart from the model's (lags, signs, the deflection's
    /// scale), as the self-calibration found them; corrected in front of every observer. Absent = every
    /// channel in step and the deflection the wheel's travel.
    #[serde(default, skip_serializing_if = "SensorAlignment::is_identity")]
    pub sensors: SensorAlignment,
}

fn default_rate() -> f64 {
    200.0
}
/// Wheelbase of a file without one: a mid-size car's, m.
fn default_wheelbase() -> f64 {
    2.7
}
/// Track of a file without one: a mid-size car's, m.
fn default_track() -> f64 {
    1.55
}
fn one() -> f64 {
    1.0
}

/// Names of the built-in vehicle presets.
pub const PRESET_NAMES: [&str; 4] = ["sedan", "suv", "compact", "inove"];

impl VehicleConfig {
    /// A built-in preset by name; the error lists the valid names.
    ///
    /// - `sedan`: the mid-size car (m_s 315 kg, m_us 37.5 kg, k_s 29.5 kN/m,
    ///   k_t 210 kN/m, damping 800/1500/3000 N·s/m): body 1.45 Hz, wheel 12.6 Hz.
    /// - `suv`: heavier body on stiffer springs and bigger tyres (m_s 520 kg, m_us 62 kg,
    ///   k_s 42 kN/m, k_t 300 kN/m, damping 1300/2400/4800 N·s/m): body ≈ 1.36 Hz, wheel ≈ 12 Hz.
    /// - `compact`: a small hatchback (m_s 240 kg, m_us 30 kg, k_s 22 kN/m, k_t 180 kN/m,
    ///   damping 600/1150/2300 N·s/m): body ≈ 1.45 Hz, wheel ≈ 13 Hz.
    /// - `inove`: the paper's 1:5 rig car (m_s 2.27 kg, m_us 0.25 kg, k_s 1396 N/m,
    ///   k_t 12270 N/m, c ≈ 68.8 N·s/m; ER levels 40/68.8/100), roads scaled 1:5.
    pub fn preset(name: &str) -> Result<VehicleConfig> {
        let (wheelbase_m, track_m) = match name {
            "suv" => (2.9, 1.65),
            "compact" => (2.5, 1.45),
            // The 1:5 rig car.
            "inove" => (0.54, 0.31),
            _ => (default_wheelbase(), default_track()),
        };
        let (m_s, m_us, k_s, k_t, levels, scale): (f64, f64, f64, f64, [f64; 3], f64) = match name {
            "sedan" => (
                315.0,
                37.5,
                29_500.0,
                210_000.0,
                [800.0, 1500.0, 3000.0],
                1.0,
            ),
            "suv" => (
                520.0,
                62.0,
                42_000.0,
                300_000.0,
                [1300.0, 2400.0, 4800.0],
                1.0,
            ),
            "compact" => (
                240.0,
                30.0,
                22_000.0,
                180_000.0,
                [600.0, 1150.0, 2300.0],
                1.0,
            ),
            "inove" => (2.27, 0.25, 1396.0, 12_270.0, [40.0, 68.8, 100.0], 0.2),
            _ => {
                return Err(EstimatorError::UnknownName {
                    kind: "vehicle",
                    name: name.to_string(),
                    valid: PRESET_NAMES.join(", "),
                });
            }
        };
        Ok(VehicleConfig {
            name: name.to_string(),
            sample_rate_hz: 200.0,
            road_scale: scale,
            quarter_car: QuarterCarParams {
                m_s_kg: m_s,
                m_us_kg: m_us,
                k_s_n_per_m: k_s,
                k_t_n_per_m: k_t,
                c_nominal_ns_per_m: levels[1],
                damping_levels_ns_per_m: levels.to_vec(),
            },
            noise: SensorNoise::NONE,
            arx: None,
            wheelbase_m,
            track_m,
            sensors: SensorAlignment::IDENTITY,
        })
    }

    /// The vehicle as the estimators must see it for a drive sampled at `sample_rate_hz`: the
    /// physical model is rediscretised at that rate (a preset or identified car runs at any
    /// rate), and a channel's lag in [`SensorAlignment`] is carried over as a time. An
    /// identified ARX model, which only exists at its own rate, is checked when the paper's
    /// observer is built.
    pub fn at_rate(&self, sample_rate_hz: f64) -> VehicleConfig {
        VehicleConfig {
            sample_rate_hz,
            sensors: self.sensors.at_rate(self.sample_rate_hz, sample_rate_hz),
            ..self.clone()
        }
    }

    /// Validates every field, naming the first bad one.
    pub fn validate(&self) -> Result<()> {
        check_range(
            "sample_rate_hz",
            self.sample_rate_hz,
            10.0,
            100_000.0,
            "10 .. 100000 Hz",
        )?;
        check_range("road_scale", self.road_scale, 1e-3, 1e3, "0.001 .. 1000")?;
        check_range("wheelbase_m", self.wheelbase_m, 0.05, 20.0, "0.05 .. 20 m")?;
        check_range("track_m", self.track_m, 0.05, 5.0, "0.05 .. 5 m")?;
        self.quarter_car.validate()?;
        self.noise.validate()?;
        self.sensors.validate()?;
        if let Some(arx) = &self.arx {
            if arx.a.first() != Some(&1.0) {
                return Err(EstimatorError::OutOfRange {
                    name: "arx.a[0]",
                    value: arx.a.first().copied().unwrap_or(f64::NAN),
                    expected: "a[0] = 1 (monic A)",
                });
            }
            if arx.a.iter().chain(arx.b.iter()).any(|x| !x.is_finite()) {
                return Err(EstimatorError::OutOfRange {
                    name: "arx",
                    value: f64::NAN,
                    expected: "finite coefficients",
                });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_valid_and_sedan_matches_its_modes() {
        for name in PRESET_NAMES {
            VehicleConfig::preset(name).unwrap().validate().unwrap();
        }
        let (body, wheel) = VehicleConfig::preset("sedan")
            .unwrap()
            .quarter_car
            .natural_frequencies_hz();
        assert!((body - 1.46).abs() < 0.05, "{body}");
        assert!((wheel - 12.6).abs() < 0.3, "{wheel}");
        let err = VehicleConfig::preset("tractor").unwrap_err().to_string();
        assert!(err.contains("sedan, suv, compact, inove"), "{err}");
    }
}
