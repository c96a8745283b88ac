//! Constant sensor offsets, removed from the channels the quarter-car model reads.
//!
//! The model is written about the static equilibrium: with the body and the wheel at rest the
//! suspension force k_s z_def + F is zero, and over any long stretch both accelerations average
//! to zero (the speeds they integrate to stay bounded). A real corner's channels do not read
//! that way: a ride-height sensor has its zero wherever it was fitted, a payload sags the
//! suspension by Δm g / k_s (3.7 cm for 110 kg on a 29.5 kN/m spring), and accelerometers and
//! load cells carry a bias. Such an offset is not a road, but the model has nothing else to put
//! it in: a 37 mm deflection offset cut the team's recorded urban drive from 98.6 to 72.7 %.
//!
//! Each channel's offset is its running mean: the plain mean of the samples so far, then an
//! exponential one of time constant `window_s` (the first samples of a drive weigh no more than
//! the later ones). Removing the deflection's and the force's means apart keeps the suspension
//! force's combination right, because the model only ever uses k_s z_def + F, whose mean is
//! zero. The window is far longer than any road wavelength the classifier reads (at 20 s the
//! removal is a high-pass at 0.008 Hz; the band starts at 0.3 Hz or above), so it takes nothing
//! from the road.

use crate::drive::{DriveSample, Measurement};

/// The channels whose offsets are removed, in [`SensorOffsets::mean`] order.
const CHANNELS: usize = 4;

/// The corrected channels of `m`, in [`SensorOffsets::mean`] order.
fn channels(m: &Measurement) -> [f64; CHANNELS] {
    [m.z_def_m, m.zdd_s_mps2, m.zdd_us_mps2, m.f_damper_n]
}

/// [`channels`], to be written.
fn channels_mut(m: &mut Measurement) -> [&mut f64; CHANNELS] {
    [
        &mut m.z_def_m,
        &mut m.zdd_s_mps2,
        &mut m.zdd_us_mps2,
        &mut m.f_damper_n,
    ]
}

/// Running offsets of the deflection, both accelerations and the damper force of one corner.
#[derive(Debug, Clone, Copy)]
pub(crate) struct SensorOffsets {
    /// Weight of a new sample once the plain mean has `1 / min_weight` samples (0 = off).
    min_weight: f64,
    /// Running means: z_def, z̈_s, z̈_us, F.
    mean: [f64; CHANNELS],
    /// Finite samples seen per channel.
    count: [f64; CHANNELS],
}

impl SensorOffsets {
    /// Offsets averaged over `window_s` at `sample_rate_hz`; `window_s` = 0 removes nothing.
    pub(crate) fn new(window_s: f64, sample_rate_hz: f64) -> SensorOffsets {
        let samples = window_s * sample_rate_hz;
        SensorOffsets {
            min_weight: if samples >= 1.0 { 1.0 / samples } else { 0.0 },
            mean: [0.0; CHANNELS],
            count: [0.0; CHANNELS],
        }
    }

    /// `m` with the offsets removed, this sample included in them. A non-finite channel stays
    /// as it is and does not move its offset.
    pub(crate) fn correct(&mut self, m: &Measurement) -> Measurement {
        if self.min_weight == 0.0 {
            return *m;
        }
        let mut out = *m;
        for (i, x) in channels_mut(&mut out).into_iter().enumerate() {
            if !x.is_finite() {
                continue;
            }
            // Past the window's length the weight is fixed: no division per sample.
            let weight = if self.count[i] * self.min_weight < 1.0 {
                self.count[i] += 1.0;
                (1.0 / self.count[i]).max(self.min_weight)
            } else {
                self.min_weight
            };
            self.mean[i] += weight * (*x - self.mean[i]);
            *x -= self.mean[i];
        }
        out
    }

    /// `samples` with the whole drive's offsets removed: what the running means tend to, for
    /// a drive read at once (identification). A non-finite channel stays as it is.
    pub(crate) fn removed_from_drive(samples: &[DriveSample]) -> Vec<DriveSample> {
        let mut sum = [0.0; CHANNELS];
        let mut count = [0usize; CHANNELS];
        for s in samples {
            for (i, x) in channels(&s.m).into_iter().enumerate() {
                if x.is_finite() {
                    sum[i] += x;
                    count[i] += 1;
                }
            }
        }
        let mean: [f64; CHANNELS] = std::array::from_fn(|i| {
            if count[i] > 0 {
                sum[i] / count[i] as f64
            } else {
                0.0
            }
        });
        samples
            .iter()
            .map(|s| {
                let mut out = *s;
                for (x, offset) in channels_mut(&mut out.m).into_iter().zip(mean) {
                    *x -= offset;
                }
                out
            })
            .collect()
    }

    /// The offsets now: deflection (m), body and wheel acceleration (m/s²), force (N).
    #[cfg(test)]
    pub(crate) fn offsets(&self) -> [f64; CHANNELS] {
        self.mean
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(k: usize, offsets: [f64; 4]) -> Measurement {
        let t = k as f64 / 200.0;
        let wave = (std::f64::consts::TAU * 1.3 * t).sin();
        Measurement {
            t_s: t,
            v_mps: 10.0,
            z_s_m: 0.0,
            z_us_m: 0.0,
            z_def_m: 0.01 * wave + offsets[0],
            zdd_s_mps2: 0.7 * wave + offsets[1],
            zdd_us_mps2: -3.0 * wave + offsets[2],
            f_damper_n: 150.0 * wave + offsets[3],
        }
    }

    #[test]
    fn constant_offsets_are_found_and_removed_and_the_motion_kept() {
        let offsets = [0.037, 0.2, -0.15, 25.0];
        let mut o = SensorOffsets::new(20.0, 200.0);
        let mut last = Measurement::default();
        for k in 0..200 * 120 {
            last = o.correct(&sample(k, offsets));
        }
        let found = o.offsets();
        let tolerance = [2e-4, 0.01, 0.03, 1.0];
        for i in 0..4 {
            assert!(
                (found[i] - offsets[i]).abs() < tolerance[i],
                "channel {i}: offset {} found as {}",
                offsets[i],
                found[i]
            );
        }
        let clean = sample(200 * 120 - 1, [0.0; 4]);
        assert!((last.z_def_m - clean.z_def_m).abs() < 2e-4, "{last:?}");
        assert!((last.f_damper_n - clean.f_damper_n).abs() < 1.0, "{last:?}");
    }

    #[test]
    fn a_missing_channel_stays_missing_and_off_changes_nothing() {
        let mut o = SensorOffsets::new(20.0, 200.0);
        let mut m = sample(3, [0.01, 0.0, 0.0, 0.0]);
        m.zdd_us_mps2 = f64::NAN;
        let c = o.correct(&m);
        assert!(c.zdd_us_mps2.is_nan());
        assert_eq!(o.offsets()[2], 0.0);
        // The first sample is its own mean.
        assert_eq!(c.z_def_m, 0.0);
        let mut off = SensorOffsets::new(0.0, 200.0);
        assert_eq!(off.correct(&m).z_def_m, m.z_def_m);
    }

    #[test]
    fn a_drive_read_at_once_loses_its_means() {
        let offsets = [-0.02, 0.1, 0.3, -40.0];
        let drive: Vec<DriveSample> = (0..200 * 60)
            .map(|k| DriveSample {
                m: sample(k, offsets),
                z_r_true_m: None,
                class_true: None,
            })
            .collect();
        let clean = SensorOffsets::removed_from_drive(&drive);
        for i in 0..CHANNELS {
            let mean = clean.iter().map(|s| channels(&s.m)[i]).sum::<f64>() / clean.len() as f64;
            assert!(mean.abs() < 1e-9, "channel {i}: mean {mean} left");
        }
        let k = 1234;
        assert!((clean[k].m.z_def_m - sample(k, [0.0; 4]).z_def_m).abs() < 1e-9);
        assert_eq!(clean[k].m.t_s, drive[k].m.t_s);
    }
}
