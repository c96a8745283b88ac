//! The car's sensor installation as the self-calibration found it: channels read late (a slower
//! bus, a filter in the sensor), a deflection read through a linkage, channels of the other
//! sign (an accelerometer upside down, a load cell of the other convention). The model holds
//! only for samples of one instant, for the wheel's own travel and for its own signs;
//! [`SensorAlignment`] says how the recorded channels depart from that,
//! [`SensorAlignment::applied_to`] corrects a recorded drive and [`AlignedObserver`] corrects
//! the channels in front of any observer, sample by sample.

use serde::{Deserialize, Serialize};

use crate::drive::{DriveSample, Measurement};
use crate::error::{EstimatorError, Result, check_range};
use crate::pipeline::{ObserverHealth, RoadObserver, RoadOutput};

/// Largest lag, samples, a channel may have against the deflection in a vehicle file: the
/// self-calibration's ±3 samples at 200 Hz (15 ms) carried over to a drive of up to 1 kHz.
pub const MAX_SENSOR_LAG_SAMPLES: i32 = 16;

/// Smallest and largest |deflection scale| accepted: beyond them the column is more likely in
/// other units (mm, cm) than read through a linkage.
pub const DEFLECTION_SCALE_RANGE: (f64, f64) = (0.2, 5.0);

/// How the recorded channels depart from the model's: the `[sensors]` table of a vehicle file.
///
/// A lag is the number of samples a channel comes late against the deflection (negative:
/// early): its value for the instant of row k is on row k + lag. The deflection is read as
/// `deflection_scale` × the wheel's travel z_s − z_us (a motion ratio; negative when the sensor
/// is mounted the other way round).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorAlignment {
    /// Metres of `z_def` per metre of wheel travel (default 1).
    pub deflection_scale: f64,
    /// Sign `zdd_s` reads the body's acceleration with: 1, or −1 for an accelerometer mounted
    /// upside down (default 1).
    pub zdd_s_sign: i32,
    /// Sign `zdd_us` reads the wheel's acceleration with (default 1).
    pub zdd_us_sign: i32,
    /// Sign `f_damper` reads the damper force with: 1 for the model's convention
    /// F = c·(ż_s − ż_us), −1 for the other (default 1).
    pub f_damper_sign: i32,
    /// Samples `zdd_s` (body accelerometer) is late against `z_def` (default 0).
    pub zdd_s_lag_samples: i32,
    /// Samples `zdd_us` (wheel accelerometer) is late against `z_def` (default 0).
    pub zdd_us_lag_samples: i32,
    /// Samples `f_damper` is late against `z_def` (default 0).
    pub f_damper_lag_samples: i32,
}

impl Default for SensorAlignment {
    fn default() -> Self {
        SensorAlignment::IDENTITY
    }
}

impl SensorAlignment {
    /// Every channel in step, the deflection the wheel's travel: nothing to correct.
    pub const IDENTITY: SensorAlignment = SensorAlignment {
        deflection_scale: 1.0,
        zdd_s_sign: 1,
        zdd_us_sign: 1,
        f_damper_sign: 1,
        zdd_s_lag_samples: 0,
        zdd_us_lag_samples: 0,
        f_damper_lag_samples: 0,
    };

    /// True when nothing is corrected.
    pub fn is_identity(&self) -> bool {
        *self == SensorAlignment::IDENTITY
    }

    /// The lags of z̈_s, z̈_us and F, samples.
    pub fn lags(&self) -> [i32; 3] {
        [
            self.zdd_s_lag_samples,
            self.zdd_us_lag_samples,
            self.f_damper_lag_samples,
        ]
    }

    /// Validates every field, naming the first bad one.
    pub fn validate(&self) -> Result<()> {
        let (lo, hi) = DEFLECTION_SCALE_RANGE;
        let s = self.deflection_scale;
        if !(s.is_finite() && (lo..=hi).contains(&s.abs())) {
            return Err(EstimatorError::OutOfRange {
                name: "sensors.deflection_scale",
                value: s,
                expected: "0.2 .. 5 in magnitude (metres of z_def per metre of wheel travel)",
            });
        }
        for (name, sign) in [
            ("sensors.zdd_s_sign", self.zdd_s_sign),
            ("sensors.zdd_us_sign", self.zdd_us_sign),
            ("sensors.f_damper_sign", self.f_damper_sign),
        ] {
            if sign != 1 && sign != -1 {
                return Err(EstimatorError::OutOfRange {
                    name,
                    value: f64::from(sign),
                    expected: "1, or -1 for a channel of the opposite sign",
                });
            }
        }
        let m = f64::from(MAX_SENSOR_LAG_SAMPLES);
        for (name, lag) in [
            ("sensors.zdd_s_lag_samples", self.zdd_s_lag_samples),
            ("sensors.zdd_us_lag_samples", self.zdd_us_lag_samples),
            ("sensors.f_damper_lag_samples", self.f_damper_lag_samples),
        ] {
            check_range(name, f64::from(lag), -m, m, "-16 .. 16 samples")?;
        }
        Ok(())
    }

    /// What is corrected, in words ("f_damper 1 sample (5.0 ms) late; z_def read at 0.700 ×
    /// the wheel's travel"; "every channel in step" for the identity), at `fs` samples/s.
    pub fn describe(&self, fs: f64) -> String {
        let mut parts: Vec<String> = [
            ("zdd_s", self.zdd_s_lag_samples),
            ("zdd_us", self.zdd_us_lag_samples),
            ("f_damper", self.f_damper_lag_samples),
        ]
        .into_iter()
        .filter(|&(_, lag)| lag != 0)
        .map(|(name, lag)| {
            format!(
                "{name} {} sample(s) ({:.1} ms) {}",
                lag.abs(),
                1e3 * f64::from(lag.abs()) / fs,
                if lag > 0 { "late" } else { "early" }
            )
        })
        .collect();
        for (name, sign, what) in [
            ("zdd_s", self.zdd_s_sign, "mounted upside down"),
            ("zdd_us", self.zdd_us_sign, "mounted upside down"),
            ("f_damper", self.f_damper_sign, "the other sign convention"),
        ] {
            if sign == -1 {
                parts.push(format!("{name} reversed ({what})"));
            }
        }
        if self.deflection_scale != 1.0 {
            parts.push(format!(
                "z_def read at {:.3} × the wheel's travel",
                self.deflection_scale
            ));
        }
        if parts.is_empty() {
            "every channel in step, z_def the wheel's travel".into()
        } else {
            parts.join("; ")
        }
    }

    /// The same installation for a drive sampled at `to_hz` instead of `from_hz`: each lag is
    /// a time, rounded to the new rate's samples (and held within ±16 of them).
    pub fn at_rate(&self, from_hz: f64, to_hz: f64) -> SensorAlignment {
        let m = MAX_SENSOR_LAG_SAMPLES;
        let lag = |l: i32| {
            let scaled = (f64::from(l) * to_hz / from_hz).round();
            if scaled.is_finite() {
                (scaled as i32).clamp(-m, m)
            } else {
                l
            }
        };
        SensorAlignment {
            zdd_s_lag_samples: lag(self.zdd_s_lag_samples),
            zdd_us_lag_samples: lag(self.zdd_us_lag_samples),
            f_damper_lag_samples: lag(self.f_damper_lag_samples),
            ..*self
        }
    }

    /// Samples the latest channel comes after the deflection (0 when none is late): what an
    /// online correction must wait before a sample's channels are all in.
    pub fn delay_samples(&self) -> usize {
        self.lags().into_iter().max().unwrap_or(0).max(0) as usize
    }

    /// The measurement of one instant from the rows its channels are on: `reference` for the
    /// deflection, time, speed and positions, then the rows holding z̈_s, z̈_us and F for that
    /// instant (`None` where that row is outside the drive). A channel's row counts only if its
    /// time is the reference's plus the lag, within half a sample at `fs`: across a gap in the
    /// time column (rows lost), or where a time is missing, the channel is missing.
    fn compose(
        &self,
        reference: &Measurement,
        channels: [Option<&Measurement>; 3],
        fs: f64,
    ) -> Measurement {
        let read = |row: Option<&Measurement>, lag: i32, value: fn(&Measurement) -> f64| {
            let in_time = |m: &Measurement| {
                lag == 0 || (m.t_s - reference.t_s - f64::from(lag) / fs).abs() <= 0.5 / fs
            };
            row.filter(|m| in_time(m)).map_or(f64::NAN, value)
        };
        let [body, wheel, force] = channels;
        let [l_body, l_wheel, l_force] = self.lags();
        Measurement {
            z_def_m: reference.z_def_m / self.deflection_scale,
            zdd_s_mps2: f64::from(self.zdd_s_sign) * read(body, l_body, |m| m.zdd_s_mps2),
            zdd_us_mps2: f64::from(self.zdd_us_sign) * read(wheel, l_wheel, |m| m.zdd_us_mps2),
            f_damper_n: f64::from(self.f_damper_sign) * read(force, l_force, |m| m.f_damper_n),
            ..*reference
        }
    }

    /// A recorded drive with its channels corrected: each row holds the channels of its own
    /// instant (a channel whose row for it lies outside the drive is missing there) and the
    /// wheel's travel. The truth columns are the reference row's. `fs` is the drive's sample
    /// rate, samples/s.
    pub fn applied_to(&self, samples: &[DriveSample], fs: f64) -> Vec<DriveSample> {
        let n = samples.len() as i64;
        let at = |k: usize, lag: i32| {
            let j = k as i64 + i64::from(lag);
            (0..n).contains(&j).then(|| &samples[j as usize].m)
        };
        samples
            .iter()
            .enumerate()
            .map(|(k, s)| DriveSample {
                m: self.compose(&s.m, self.lags().map(|lag| at(k, lag)), fs),
                ..*s
            })
            .collect()
    }
}

/// Rows an [`AlignedObserver`] keeps: every lag from −16 to +16 reachable from one reference
/// row.
const RING: usize = 2 * MAX_SENSOR_LAG_SAMPLES as usize + 1;

/// An observer fed through the car's [`SensorAlignment`]: each sample's channels are gathered
/// from the rows they arrive on, given their signs, and the deflection rescaled to the wheel's
/// travel, then handed on. A late channel is waited for ([`SensorAlignment::delay_samples`]
/// more look-ahead); at the end of a drive the last instants go on with that channel missing.
/// Allocation-free.
pub struct AlignedObserver {
    inner: Box<dyn RoadObserver>,
    alignment: SensorAlignment,
    /// Sample rate, samples/s: a channel's row must lie its lag later in time.
    sample_rate_hz: f64,
    rows: [Measurement; RING],
    received: usize,
}

impl AlignedObserver {
    /// Wraps `inner`, for samples `1 / sample_rate_hz` apart. `alignment` is expected valid
    /// ([`SensorAlignment::validate`]; the observer's design validates the vehicle's): lags
    /// beyond ±16 samples would read the wrong rows.
    pub fn new(
        inner: Box<dyn RoadObserver>,
        alignment: SensorAlignment,
        sample_rate_hz: f64,
    ) -> Self {
        AlignedObserver {
            inner,
            alignment,
            sample_rate_hz,
            rows: [Measurement::default(); RING],
            received: 0,
        }
    }

    /// The measurement of the instant of row `r`, from the rows received so far.
    fn instant(&self, r: usize) -> Measurement {
        let newest = self.received - 1;
        let row = |lag: i32| {
            let j = r as i64 + i64::from(lag);
            (j >= 0 && (j as usize) <= newest).then(|| &self.rows[j as usize % RING])
        };
        self.alignment.compose(
            &self.rows[r % RING],
            self.alignment.lags().map(row),
            self.sample_rate_hz,
        )
    }
}

impl RoadObserver for AlignedObserver {
    fn step(&mut self, m: &Measurement) -> Option<RoadOutput> {
        self.rows[self.received % RING] = *m;
        self.received += 1;
        let delay = self.alignment.delay_samples();
        let r = (self.received - 1).checked_sub(delay)?;
        let aligned = self.instant(r);
        self.inner.step(&aligned)
    }

    fn lag_samples(&self) -> usize {
        self.inner.lag_samples() + self.alignment.delay_samples()
    }

    fn finish(&mut self, out: &mut dyn FnMut(RoadOutput)) {
        let first = self.received.saturating_sub(self.alignment.delay_samples());
        for r in first..self.received {
            let aligned = self.instant(r);
            if let Some(o) = self.inner.step(&aligned) {
                out(o);
            }
        }
        self.inner.finish(out);
    }

    fn health(&self) -> ObserverHealth {
        self.inner.health()
    }

    fn parameters(&self) -> &[f64] {
        self.inner.parameters()
    }

    fn sprung_mass_kg(&self) -> Option<f64> {
        self.inner.sprung_mass_kg()
    }

    fn body_accel_bias_mps2(&self) -> Option<f64> {
        // That of the channel as corrected (its sign applied).
        self.inner.body_accel_bias_mps2()
    }

    fn wheel(&self) -> Option<(f64, f64)> {
        self.inner.wheel()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An observer that hands back each sample's deflection, wheel acceleration and force
    /// packed into the road output, with no look-ahead: what came in, in order.
    struct Echo;

    impl RoadObserver for Echo {
        fn step(&mut self, m: &Measurement) -> Option<RoadOutput> {
            Some(RoadOutput {
                z_r_hat_m: m.z_def_m + 100.0 * m.zdd_us_mps2 + 10_000.0 * m.f_damper_n,
                valid: m.zdd_s_mps2.is_finite() && m.f_damper_n.is_finite(),
            })
        }
        fn health(&self) -> ObserverHealth {
            ObserverHealth::default()
        }
    }

    fn row(k: usize) -> DriveSample {
        let x = k as f64;
        DriveSample {
            m: Measurement {
                t_s: x,
                v_mps: 10.0,
                z_s_m: 0.0,
                z_us_m: 0.0,
                z_def_m: 0.7 * x,
                zdd_s_mps2: x,
                zdd_us_mps2: x,
                f_damper_n: x,
            },
            z_r_true_m: None,
            class_true: None,
        }
    }

    #[test]
    fn online_and_offline_corrections_agree_row_for_row() {
        // The force 2 rows late, the wheel accelerometer 1 early and upside down, the
        // deflection at 0.7.
        let alignment = SensorAlignment {
            deflection_scale: 0.7,
            zdd_us_sign: -1,
            zdd_s_lag_samples: 0,
            zdd_us_lag_samples: -1,
            f_damper_lag_samples: 2,
            ..SensorAlignment::IDENTITY
        };
        let drive: Vec<DriveSample> = (0..20).map(row).collect();
        let offline = alignment.applied_to(&drive, 1.0);
        // Row 5's instant: deflection 5 (rescaled), wheel from row 4 (reversed), force from 7.
        let m = offline[5].m;
        assert!((m.z_def_m - 5.0).abs() < 1e-12, "{m:?}");
        assert_eq!((m.zdd_us_mps2, m.f_damper_n, m.t_s), (-4.0, 7.0, 5.0));
        assert!(offline[0].m.zdd_us_mps2.is_nan());
        assert!(offline[18].m.f_damper_n.is_nan() && offline[19].m.f_damper_n.is_nan());
        // The row of t = 10 s lost: the rows two on from t = 8 and 9 s are not their force's
        // (t = 11, 12 s), the row before t = 11 s not its wheel's.
        let gap: Vec<DriveSample> = (0..20).filter(|&k| k != 10).map(row).collect();
        let gapped = alignment.applied_to(&gap, 1.0);
        let at = |t: f64| gapped.iter().find(|s| s.m.t_s == t).unwrap().m;
        assert!(at(8.0).f_damper_n.is_nan() && at(9.0).f_damper_n.is_nan());
        assert!(at(11.0).zdd_us_mps2.is_nan());
        assert_eq!((at(7.0).f_damper_n, at(11.0).f_damper_n), (9.0, 13.0));

        for (drive, offline) in [(&drive, &offline), (&gap, &gapped)] {
            let mut online = AlignedObserver::new(Box::new(Echo), alignment, 1.0);
            assert_eq!(online.lag_samples(), 2);
            let mut out = Vec::new();
            for s in drive {
                out.extend(online.step(&s.m));
            }
            assert_eq!(out.len(), drive.len() - 2, "two rows wait for their force");
            online.finish(&mut |o| out.push(o));
            assert_eq!(out.len(), drive.len(), "one output per sample");
            for (k, (o, s)) in out.iter().zip(offline).enumerate() {
                let mut echo = Echo;
                let want = echo.step(&s.m).unwrap();
                assert_eq!(o.valid, want.valid, "row {k}");
                assert_eq!(o.z_r_hat_m.to_bits(), want.z_r_hat_m.to_bits(), "row {k}");
            }
        }
    }

    #[test]
    fn the_identity_changes_nothing_and_bad_alignments_are_named() {
        let drive: Vec<DriveSample> = (0..5).map(row).collect();
        let same = SensorAlignment::IDENTITY.applied_to(&drive, 1.0);
        assert!(same.iter().zip(&drive).all(|(a, b)| a.m == b.m));
        assert_eq!(SensorAlignment::IDENTITY.delay_samples(), 0);
        for (bad, field) in [
            (
                SensorAlignment {
                    deflection_scale: 1000.0,
                    ..SensorAlignment::IDENTITY
                },
                "sensors.deflection_scale",
            ),
            (
                SensorAlignment {
                    deflection_scale: f64::NAN,
                    ..SensorAlignment::IDENTITY
                },
                "sensors.deflection_scale",
            ),
            (
                SensorAlignment {
                    f_damper_lag_samples: 17,
                    ..SensorAlignment::IDENTITY
                },
                "sensors.f_damper_lag_samples",
            ),
            (
                SensorAlignment {
                    zdd_s_sign: 0,
                    ..SensorAlignment::IDENTITY
                },
                "sensors.zdd_s_sign",
            ),
        ] {
            let e = bad.validate().unwrap_err().to_string();
            assert!(e.contains(field), "{e}");
        }
        let reversed = SensorAlignment {
            deflection_scale: -1.0,
            ..SensorAlignment::IDENTITY
        };
        reversed.validate().unwrap();
        // A lag is a time: 2 samples at 200 Hz are 10 ms, 1 sample at 100 Hz, 10 at 1 kHz.
        let late = SensorAlignment {
            f_damper_lag_samples: 2,
            zdd_us_lag_samples: -3,
            ..SensorAlignment::IDENTITY
        };
        let at = |hz: f64| {
            let a = late.at_rate(200.0, hz);
            (a.f_damper_lag_samples, a.zdd_us_lag_samples)
        };
        assert_eq!(
            (at(100.0), at(1000.0), at(200.0)),
            ((1, -2), (10, -15), (2, -3))
        );
        let car = crate::vehicle::VehicleConfig {
            sensors: late,
            ..crate::vehicle::VehicleConfig::preset("sedan").unwrap()
        };
        let fast = car.at_rate(1000.0);
        assert_eq!(fast.sample_rate_hz, 1000.0);
        assert_eq!(fast.sensors.f_damper_lag_samples, 10);
        fast.validate().unwrap();
    }

    #[test]
    fn a_car_with_a_late_force_a_linkage_and_a_reversed_accelerometer_reads_as_clean() {
        use crate::identify::{SelfCalibSettings, self_calibrate};
        use crate::methods::{ClassifierMethod, MethodSettings, ObserverMethod, build_pipeline};
        use crate::sim::quarter_car::{SimulationOptions, simulate};
        use crate::sim::scenario::build_scenario;
        use crate::vehicle::{SensorNoise, VehicleConfig};
        let car = VehicleConfig::preset("sedan").unwrap();
        let drive = |scenario: &str, seed: u64| {
            let spec = build_scenario(scenario, &car, seed).unwrap();
            let opts = SimulationOptions::noisy(SensorNoise::REALISTIC, seed + 100);
            simulate(&spec, &car.quarter_car, &opts, None)
                .unwrap()
                .samples
        };
        // The force one row late, the deflection read on a linkage of ratio 0.7 with the force
        // at its damper, and the wheel's accelerometer mounted upside down.
        let installed = |clean: &[DriveSample]| {
            let mut out = clean.to_vec();
            for (k, s) in out.iter_mut().enumerate() {
                s.m.z_def_m *= 0.7;
                s.m.zdd_us_mps2 = -s.m.zdd_us_mps2;
                s.m.f_damper_n = match k.checked_sub(1) {
                    Some(j) => clean[j].m.f_damper_n / 0.7,
                    None => f64::NAN,
                };
            }
            out
        };
        let identified = |cal: &[DriveSample]| {
            let id = self_calibrate(cal, 200.0, &SelfCalibSettings::default()).unwrap();
            VehicleConfig {
                quarter_car: id.params,
                noise: id.noise,
                sensors: id.sensors,
                ..car.clone()
            }
        };
        let accuracy = |vehicle: &VehicleConfig, d: &[DriveSample]| {
            let settings = MethodSettings::default();
            let mut pipeline = build_pipeline(
                ObserverMethod::Kalman,
                ClassifierMethod::Spatial,
                vehicle,
                &settings,
            )
            .unwrap();
            let mut out = Vec::new();
            for s in d {
                out.extend(pipeline.push(&s.m));
            }
            pipeline.finish(&mut |e| out.push(e));
            assert_eq!(out.len(), d.len(), "one estimate per sample");
            crate::metrics::overall_accuracy(d, &out)
        };
        let (cal, test) = (drive("calibration", 3), drive("urban", 4));
        let reference = accuracy(&identified(&cal), &test);
        let as_installed = identified(&installed(&cal));
        assert_eq!(as_installed.sensors.f_damper_lag_samples, 1);
        assert_eq!(as_installed.sensors.zdd_us_sign, -1);
        assert!((as_installed.sensors.deflection_scale - 0.7).abs() < 0.005);
        let through = accuracy(&as_installed, &installed(&test));
        assert!(reference > 0.9, "clean channels: {reference}");
        assert!(
            (through - reference).abs() < 0.003,
            "corrected channels {through} against clean {reference}"
        );
        // The same car without its [sensors] reads the channels as they come, and wrong.
        let uncorrected = VehicleConfig {
            sensors: SensorAlignment::IDENTITY,
            ..as_installed
        };
        let raw = accuracy(&uncorrected, &installed(&test));
        assert!(
            raw < reference - 0.02,
            "uncorrected {raw} against clean {reference}"
        );
    }
}
