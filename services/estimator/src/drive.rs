//! One sample of a drive: what the sensors of one suspension corner measured, and (for simulated
//! or rig data) the truth it is scored against.

use crate::iso8608::IsoClass;

/// The sensor channels of one corner at one instant, SI units (the drive-CSV columns).
///
/// A non-finite channel means that channel is missing for this sample; consumers treat the
/// sample as a missing observation for every channel they need (see [`Measurement::is_complete`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Measurement {
    /// Time since the start of the drive, s.
    pub t_s: f64,
    /// Longitudinal speed, m/s.
    pub v_mps: f64,
    /// Sprung-mass vertical position, m.
    pub z_s_m: f64,
    /// Unsprung-mass vertical position, m.
    pub z_us_m: f64,
    /// Suspension deflection z_s − z_us, m.
    pub z_def_m: f64,
    /// Sprung-mass vertical acceleration, m/s².
    pub zdd_s_mps2: f64,
    /// Unsprung-mass vertical acceleration, m/s².
    pub zdd_us_mps2: f64,
    /// Damper force (positive in compression of the damper's extension speed convention
    /// F = c·(ż_s − ż_us)), N.
    pub f_damper_n: f64,
}

impl Measurement {
    /// Unsprung-mass position, m: the `z_us` channel, or z_s − z_def where it is missing.
    pub fn unsprung_position_m(&self) -> f64 {
        if self.z_us_m.is_finite() {
            self.z_us_m
        } else {
            self.z_s_m - self.z_def_m
        }
    }

    /// True when every sensor channel and the speed are finite.
    pub fn is_complete(&self) -> bool {
        [
            self.t_s,
            self.v_mps,
            self.z_s_m,
            self.z_us_m,
            self.z_def_m,
            self.zdd_s_mps2,
            self.zdd_us_mps2,
            self.f_damper_n,
        ]
        .iter()
        .all(|x| x.is_finite())
    }
}

/// One row of a drive: the measurement plus optional truth.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DriveSample {
    /// The sensor channels.
    pub m: Measurement,
    /// True road height under the tyre, m, where known.
    pub z_r_true_m: Option<f64>,
    /// True ISO class, where one applies (`None` = not scored: non-ISO road or standing still).
    pub class_true: Option<IsoClass>,
}

/// A whole drive in memory, with its sample rate.
#[derive(Debug, Clone, Default)]
pub struct Drive {
    /// Rows in time order.
    pub samples: Vec<DriveSample>,
    /// Sample rate, Hz (from the time column or the simulator).
    pub sample_rate_hz: f64,
}

impl Drive {
    /// Sample period, s.
    pub fn sample_period_s(&self) -> f64 {
        1.0 / self.sample_rate_hz
    }

    /// True when every sample carries the true road height.
    pub fn has_road_truth(&self) -> bool {
        !self.samples.is_empty() && self.samples.iter().all(|s| s.z_r_true_m.is_some())
    }

    /// Sample rate estimated from the time column (median step), if there are ≥ 2 samples.
    pub fn rate_from_time(samples: &[DriveSample]) -> Option<f64> {
        if samples.len() < 2 {
            return None;
        }
        let mut steps: Vec<f64> = samples
            .windows(2)
            .map(|w| w[1].m.t_s - w[0].m.t_s)
            .filter(|d| d.is_finite() && *d > 0.0)
            .collect();
        if steps.is_empty() {
            return None;
        }
        steps.sort_by(f64::total_cmp);
        let dt = steps[steps.len() / 2];
        // Round to a whole number of Hz when that is within rounding of the CSV's time column.
        let rate = 1.0 / dt;
        let rounded = rate.round();
        Some(if (rate - rounded).abs() < 1e-3 * rate {
            rounded
        } else {
            rate
        })
    }
}
