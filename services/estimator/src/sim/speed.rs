//! Speed profiles, temporal-only roads, and the road as the tyre sees it in time.
//!
//! # Design
//! - [`SpeedProfile`]: piecewise-linear speed through breakpoints (t, v); two breakpoints at the
//!   same time make a step (speed is right-continuous: the later breakpoint wins from that
//!   instant on); v = 0 stretches are stops. Before the first breakpoint the first speed holds,
//!   after the last the last speed holds. Distance is the exact integral (trapezoids on each
//!   linear piece, prefix sums built once), so `distance_at` is O(log n) and allocation-free.
//! - [`TemporalRoadSpec`] / [`TemporalRoad`]: road heights defined in time, independent of
//!   speed (a rig's actuator): a sine, a stepped sine ("chirp" of the paper's Fig. 11, with
//!   continuous phase at the steps), and a random-phase multisine. The multisine is periodic
//!   (period 1/spacing), so it is synthesised once by an inverse FFT on a fine time grid (≥ 64
//!   points per period of its highest frequency) and interpolated; summing hundreds of cosines
//!   at every RK4 stage would dominate the simulation time.
//! - [`DriveRoad`]: z_r(t) = h(distance(t)) + temporal(t). The true class is the spatial
//!   piece's class, and `None` as soon as a temporal part is present (a synthetic excitation
//!   is not an ISO road).

use rustfft::FftPlanner;
use rustfft::num_complex::Complex64;
use serde::{Deserialize, Serialize};

use crate::error::{EstimatorError, Result, check_range};
use crate::iso8608::IsoClass;
use crate::sim::rng::Rng;
use crate::sim::road::{Road, RoadSpec};

/// Conversion factor from km/h to m/s.
pub const KMH_TO_MPS: f64 = 1.0 / 3.6;

/// A piecewise-linear speed profile through breakpoints (t_s, v_mps), steps and stops allowed.
///
/// Serialised as the list of `[t_s, v_mps]` breakpoints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "Vec<(f64, f64)>", into = "Vec<(f64, f64)>")]
pub struct SpeedProfile {
    points: Vec<(f64, f64)>,
    /// Distance travelled from t = 0 to each breakpoint, m.
    cum_m: Vec<f64>,
}

impl SpeedProfile {
    /// A validated profile. Times must be finite, ≥ 0 and non-decreasing (equal times = a
    /// step); speeds finite and in 0..=1000 m/s.
    pub fn new(points: Vec<(f64, f64)>) -> Result<SpeedProfile> {
        if points.is_empty() {
            return Err(EstimatorError::OutOfRange {
                name: "speed.breakpoints",
                value: 0.0,
                expected: "at least one (t_s, v_mps) breakpoint",
            });
        }
        let mut prev_t = 0.0;
        for &(t, v) in &points {
            check_range("speed.t_s", t, prev_t, 1e9, "finite, >= 0, non-decreasing")?;
            check_range("speed.v_mps", v, 0.0, 1000.0, "0 .. 1000 m/s")?;
            prev_t = t;
        }
        let mut cum_m = Vec::with_capacity(points.len());
        cum_m.push(points[0].0 * points[0].1);
        for w in points.windows(2) {
            let (t0, v0) = w[0];
            let (t1, v1) = w[1];
            let last = cum_m.last().copied().unwrap_or(0.0);
            cum_m.push(last + (t1 - t0) * 0.5 * (v0 + v1));
        }
        Ok(SpeedProfile { points, cum_m })
    }

    /// A constant speed.
    pub fn constant(v_mps: f64) -> Result<SpeedProfile> {
        SpeedProfile::new(vec![(0.0, v_mps)])
    }

    /// The breakpoints (t_s, v_mps).
    pub fn breakpoints(&self) -> &[(f64, f64)] {
        &self.points
    }

    /// Index of the last breakpoint with time ≤ t, if any.
    fn segment(&self, t: f64) -> Option<usize> {
        self.points.partition_point(|p| p.0 <= t).checked_sub(1)
    }

    /// Speed at time `t_s`, m/s (right-continuous at steps).
    pub fn speed_at(&self, t_s: f64) -> f64 {
        match self.segment(t_s) {
            None => self.points[0].1,
            Some(i) if i + 1 == self.points.len() => self.points[i].1,
            Some(i) => {
                let (t0, v0) = self.points[i];
                let (t1, v1) = self.points[i + 1];
                // t0 <= t < t1 here, so t1 > t0.
                v0 + (v1 - v0) * (t_s - t0) / (t1 - t0)
            }
        }
    }

    /// Distance travelled from t = 0 to `t_s`, m (exact integral of the speed; 0 for t ≤ 0).
    pub fn distance_at(&self, t_s: f64) -> f64 {
        if t_s.is_nan() || t_s <= 0.0 {
            return 0.0;
        }
        match self.segment(t_s) {
            None => self.points[0].1 * t_s,
            Some(i) => {
                let (t0, v0) = self.points[i];
                let v = self.speed_at(t_s);
                self.cum_m[i] + (t_s - t0) * 0.5 * (v0 + v)
            }
        }
    }

    /// Time of the last breakpoint, s.
    pub fn last_breakpoint_s(&self) -> f64 {
        self.points.last().map_or(0.0, |p| p.0)
    }
}

impl TryFrom<Vec<(f64, f64)>> for SpeedProfile {
    type Error = EstimatorError;
    fn try_from(points: Vec<(f64, f64)>) -> Result<SpeedProfile> {
        SpeedProfile::new(points)
    }
}

impl From<SpeedProfile> for Vec<(f64, f64)> {
    fn from(p: SpeedProfile) -> Vec<(f64, f64)> {
        p.points
    }
}

/// A road excitation defined in time (independent of the speed).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum TemporalRoadSpec {
    /// z_r = amp · sin(2π f t).
    Sine {
        /// Frequency, Hz.
        freq_hz: f64,
        /// Amplitude, m.
        amp_m: f64,
    },
    /// A sine whose frequency steps through `freqs_hz`, `step_s` each (the last one holds),
    /// with continuous phase.
    SteppedChirp {
        /// Frequencies in order, Hz.
        freqs_hz: Vec<f64>,
        /// Duration of each frequency, s.
        step_s: f64,
        /// Amplitude, m.
        amp_m: f64,
    },
    /// Equal-amplitude random-phase sines at every multiple of `spacing_hz` inside
    /// [f_lo, f_hi], scaled to a total RMS.
    Multisine {
        /// Lowest frequency, Hz.
        f_lo_hz: f64,
        /// Highest frequency, Hz.
        f_hi_hz: f64,
        /// Frequency spacing, Hz (the signal repeats every 1/spacing s).
        spacing_hz: f64,
        /// Total RMS height, m.
        rms_m: f64,
        /// Seed of the phases.
        seed: u64,
    },
}

impl TemporalRoadSpec {
    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<()> {
        match self {
            TemporalRoadSpec::Sine { freq_hz, amp_m } => {
                check_range("freq_hz", *freq_hz, 0.0, 1e4, "0 .. 10 kHz")?;
                check_range("amp_m", *amp_m, 0.0, 10.0, "0 .. 10 m")?;
            }
            TemporalRoadSpec::SteppedChirp {
                freqs_hz,
                step_s,
                amp_m,
            } => {
                if freqs_hz.is_empty() || freqs_hz.len() > 100_000 {
                    return Err(EstimatorError::OutOfRange {
                        name: "freqs_hz",
                        value: freqs_hz.len() as f64,
                        expected: "1 .. 100000 frequencies",
                    });
                }
                for &f in freqs_hz {
                    check_range("freqs_hz", f, 0.0, 1e4, "0 .. 10 kHz")?;
                }
                check_range("step_s", *step_s, 1e-6, 1e7, "> 0 s")?;
                check_range("amp_m", *amp_m, 0.0, 10.0, "0 .. 10 m")?;
            }
            TemporalRoadSpec::Multisine {
                f_lo_hz,
                f_hi_hz,
                spacing_hz,
                rms_m,
                ..
            } => {
                check_range("f_lo_hz", *f_lo_hz, 0.0, 1e4, "0 <= f_lo_hz < f_hi_hz")?;
                check_range("f_hi_hz", *f_hi_hz, *f_lo_hz, 1e4, "0 <= f_lo_hz < f_hi_hz")?;
                check_range(
                    "spacing_hz",
                    *spacing_hz,
                    f_hi_hz / 1e5,
                    f_hi_hz.max(1e-9),
                    "f_hi_hz / 1e5 .. f_hi_hz (bounded synthesis grid)",
                )?;
                check_range("rms_m", *rms_m, 0.0, 10.0, "0 .. 10 m")?;
                if multisine_bins(*f_lo_hz, *f_hi_hz, *spacing_hz).is_none() {
                    return Err(EstimatorError::OutOfRange {
                        name: "spacing_hz",
                        value: *spacing_hz,
                        expected: "at least one multiple of spacing_hz inside [f_lo_hz, f_hi_hz]",
                    });
                }
            }
        }
        Ok(())
    }

    /// This excitation with its heights multiplied by `k`.
    pub fn scaled(mut self, k: f64) -> TemporalRoadSpec {
        match &mut self {
            TemporalRoadSpec::Sine { amp_m, .. } | TemporalRoadSpec::SteppedChirp { amp_m, .. } => {
                *amp_m *= k
            }
            TemporalRoadSpec::Multisine { rms_m, .. } => *rms_m *= k,
        }
        self
    }
}

/// Harmonic numbers (first, last) of a multisine's components, if any.
fn multisine_bins(f_lo: f64, f_hi: f64, spacing: f64) -> Option<(usize, usize)> {
    // Tolerance so that 0.5 / 0.05 is bin 10 despite rounding.
    let m_lo = ((f_lo / spacing) - 1e-9).ceil().max(1.0) as usize;
    let m_hi = ((f_hi / spacing) + 1e-9).floor() as usize;
    (m_hi >= m_lo).then_some((m_lo, m_hi))
}

#[derive(Debug, Clone)]
enum TemporalKind {
    Sine {
        omega: f64,
        amp: f64,
    },
    Chirp {
        omegas: Vec<f64>,
        /// Phase at the start of each step, rad.
        phase0: Vec<f64>,
        step_s: f64,
        amp: f64,
    },
    Periodic {
        values: Vec<f64>,
        dt_s: f64,
    },
}

/// A built temporal excitation; `height_at` is allocation-free.
#[derive(Debug, Clone)]
pub struct TemporalRoad {
    kind: TemporalKind,
}

impl TemporalRoad {
    /// Validates `spec` and builds the excitation.
    pub fn build(spec: &TemporalRoadSpec) -> Result<TemporalRoad> {
        spec.validate()?;
        let tau = std::f64::consts::TAU;
        let kind = match spec {
            TemporalRoadSpec::Sine { freq_hz, amp_m } => TemporalKind::Sine {
                omega: tau * freq_hz,
                amp: *amp_m,
            },
            TemporalRoadSpec::SteppedChirp {
                freqs_hz,
                step_s,
                amp_m,
            } => {
                let omegas: Vec<f64> = freqs_hz.iter().map(|f| tau * f).collect();
                let mut phase0 = Vec::with_capacity(omegas.len());
                let mut ph = 0.0;
                for w in &omegas {
                    phase0.push(ph);
                    ph = (ph + w * step_s).rem_euclid(tau);
                }
                TemporalKind::Chirp {
                    omegas,
                    phase0,
                    step_s: *step_s,
                    amp: *amp_m,
                }
            }
            TemporalRoadSpec::Multisine {
                f_lo_hz,
                f_hi_hz,
                spacing_hz,
                rms_m,
                seed,
            } => {
                let (m_lo, m_hi) =
                    multisine_bins(*f_lo_hz, *f_hi_hz, *spacing_hz).ok_or_else(|| {
                        EstimatorError::Numerical("multisine has no component".into())
                    })?;
                let period = 1.0 / spacing_hz;
                let n = ((period * 64.0 * f_hi_hz).ceil() as usize)
                    .max(2 * m_hi + 2)
                    .next_power_of_two();
                let k = (m_hi - m_lo + 1) as f64;
                let amp = rms_m * (2.0 / k).sqrt();
                let mut rng = Rng::new(*seed);
                let mut buf = vec![Complex64::new(0.0, 0.0); n];
                for bin in buf.iter_mut().take(m_hi + 1).skip(m_lo) {
                    *bin = Complex64::from_polar(amp, tau * rng.uniform());
                }
                FftPlanner::<f64>::new()
                    .plan_fft_inverse(n)
                    .process(&mut buf);
                TemporalKind::Periodic {
                    values: buf.iter().map(|c| c.re).collect(),
                    dt_s: period / n as f64,
                }
            }
        };
        Ok(TemporalRoad { kind })
    }

    /// Height at time `t_s`, m.
    pub fn height_at(&self, t_s: f64) -> f64 {
        match &self.kind {
            TemporalKind::Sine { omega, amp } => amp * (omega * t_s).sin(),
            TemporalKind::Chirp {
                omegas,
                phase0,
                step_s,
                amp,
            } => {
                let t = if t_s > 0.0 { t_s } else { 0.0 };
                let i = ((t / step_s).floor() as usize).min(omegas.len() - 1);
                let t_start = i as f64 * step_s;
                amp * (phase0[i] + omegas[i] * (t - t_start)).sin()
            }
            TemporalKind::Periodic { values, dt_s } => {
                let n = values.len();
                let pos = (t_s / dt_s).rem_euclid(n as f64);
                if !pos.is_finite() {
                    return 0.0;
                }
                let j = (pos.floor() as usize).min(n - 1);
                let frac = pos - j as f64;
                let a = values[j];
                let b = values[(j + 1) % n];
                a + frac * (b - a)
            }
        }
    }
}

/// The road of a drive: an optional spatial road and an optional temporal excitation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct DriveRoadSpec {
    /// Spatial road, read at the travelled distance.
    #[serde(default)]
    pub spatial: Option<RoadSpec>,
    /// Temporal excitation added to it.
    #[serde(default)]
    pub temporal: Option<TemporalRoadSpec>,
}

/// The road as the tyre meets it in time: z_r(t) = h(distance(t)) + temporal(t).
#[derive(Debug, Clone)]
pub struct DriveRoad {
    speed: SpeedProfile,
    spatial: Option<Road>,
    temporal: Option<TemporalRoad>,
}

impl DriveRoad {
    /// Validates and builds both parts (the spatial grid is generated here, once).
    pub fn build(spec: &DriveRoadSpec, speed: SpeedProfile) -> Result<DriveRoad> {
        Ok(DriveRoad {
            speed,
            spatial: spec.spatial.as_ref().map(Road::build).transpose()?,
            temporal: spec
                .temporal
                .as_ref()
                .map(TemporalRoad::build)
                .transpose()?,
        })
    }

    /// Road height under the tyre at time `t_s`, m.
    pub fn height_at(&self, t_s: f64) -> f64 {
        let mut h = 0.0;
        if let Some(r) = &self.spatial {
            h += r.height_at(self.speed.distance_at(t_s));
        }
        if let Some(tr) = &self.temporal {
            h += tr.height_at(t_s);
        }
        h
    }

    /// True ISO class under the tyre at `t_s` (`None` on non-ISO pieces, off the road, or when
    /// a temporal excitation is present). Speed is not considered here.
    pub fn class_at(&self, t_s: f64) -> Option<IsoClass> {
        if self.temporal.is_some() {
            return None;
        }
        self.spatial
            .as_ref()
            .and_then(|r| r.class_at(self.speed.distance_at(t_s)))
    }

    /// Speed at `t_s`, m/s.
    pub fn speed_at(&self, t_s: f64) -> f64 {
        self.speed.speed_at(t_s)
    }

    /// Distance travelled at `t_s`, m.
    pub fn distance_at(&self, t_s: f64) -> f64 {
        self.speed.distance_at(t_s)
    }

    /// The speed profile.
    pub fn speed(&self) -> &SpeedProfile {
        &self.speed
    }

    /// The spatial road, if any.
    pub fn spatial(&self) -> Option<&Road> {
        self.spatial.as_ref()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::sim::road::RoadPiece;

    fn urbanish() -> SpeedProfile {
        SpeedProfile::new(vec![
            (0.0, 8.0),
            (5.0, 8.0),
            (9.0, 0.0),
            (12.0, 0.0),
            (20.0, 15.0),
            (30.0, 15.0),
            (30.0, 22.0),
            (40.0, 22.0),
        ])
        .unwrap()
    }

    #[test]
    fn distance_is_the_integral_of_speed() {
        let p = urbanish();
        // Independent: midpoint-rule integration of speed_at with a fine step.
        let h = 1e-4;
        let mut d = 0.0;
        let mut k = 0usize;
        loop {
            let t = k as f64 * h;
            if t >= 45.0 {
                break;
            }
            if k.is_multiple_of(10_000) {
                assert!(
                    (p.distance_at(t) - d).abs() < 1e-6,
                    "t {t}: {} vs {d}",
                    p.distance_at(t)
                );
            }
            d += h * p.speed_at(t + h / 2.0);
            k += 1;
        }
        assert!((p.distance_at(45.0) - d).abs() < 1e-6);
        // By hand: 40 + 16 + 0 + 60 + 150 + 220 + 5·22.
        assert!((p.distance_at(45.0) - 596.0).abs() < 1e-9);
        assert_eq!(p.distance_at(-3.0), 0.0);
    }

    #[test]
    fn steps_and_stops() {
        let p = urbanish();
        assert_eq!(p.speed_at(30.0), 22.0);
        assert_eq!(p.speed_at(29.999_999), 15.0);
        assert_eq!(p.speed_at(10.5), 0.0);
        assert_eq!(p.speed_at(100.0), 22.0);
        assert_eq!(p.speed_at(-1.0), 8.0);
        assert_eq!(p.speed_at(7.0), 4.0);
        let d1 = p.distance_at(9.5);
        assert_eq!(d1, p.distance_at(11.5));
        // Delayed first breakpoint: the first speed holds from t = 0.
        let q = SpeedProfile::new(vec![(2.0, 3.0), (4.0, 5.0)]).unwrap();
        assert!((q.distance_at(2.0) - 6.0).abs() < 1e-12);
        assert!((q.distance_at(4.0) - 14.0).abs() < 1e-12);
    }

    #[test]
    fn speed_validation_names_the_field() {
        let name = |r: Result<SpeedProfile>| match r {
            Err(EstimatorError::OutOfRange { name, .. }) => name,
            other => panic!("{other:?}"),
        };
        assert_eq!(name(SpeedProfile::new(vec![])), "speed.breakpoints");
        assert_eq!(name(SpeedProfile::new(vec![(0.0, -1.0)])), "speed.v_mps");
        assert_eq!(
            name(SpeedProfile::new(vec![(1.0, 1.0), (0.5, 1.0)])),
            "speed.t_s"
        );
        assert_eq!(name(SpeedProfile::new(vec![(f64::NAN, 1.0)])), "speed.t_s");
        assert!(SpeedProfile::try_from(vec![(0.0, 1.0)]).is_ok());
    }

    #[test]
    fn stepped_chirp_has_the_right_frequencies_and_no_phase_jump() {
        let spec = TemporalRoadSpec::SteppedChirp {
            freqs_hz: vec![1.0, 2.5, 7.0],
            step_s: 4.0,
            amp_m: 0.005,
        };
        let r = TemporalRoad::build(&spec).unwrap();
        let dt = 1e-4;
        let mut crossings = [0usize; 3];
        let mut prev = r.height_at(0.0);
        let mut max_step: f64 = 0.0;
        for k in 1..(14.0 / dt) as usize {
            let t = k as f64 * dt;
            let h = r.height_at(t);
            max_step = max_step.max((h - prev).abs());
            let i = ((t / 4.0) as usize).min(2);
            if (prev < 0.0) != (h < 0.0) {
                crossings[i] += 1;
            }
            prev = h;
        }
        // 2 crossings per period; the last step runs 6 s.
        assert!((crossings[0] as f64 - 8.0).abs() <= 1.0, "{crossings:?}");
        assert!((crossings[1] as f64 - 20.0).abs() <= 1.0, "{crossings:?}");
        assert!((crossings[2] as f64 - 84.0).abs() <= 1.0, "{crossings:?}");
        // Largest step = amp·ω_max·dt (plus rounding): no jump at the frequency changes.
        assert!(max_step <= 0.005 * std::f64::consts::TAU * 7.0 * dt * 1.01);
    }

    #[test]
    fn multisine_matches_its_direct_sum_and_rms() {
        let spec = TemporalRoadSpec::Multisine {
            f_lo_hz: 0.5,
            f_hi_hz: 30.0,
            spacing_hz: 0.05,
            rms_m: 0.002,
            seed: 4,
        };
        let r = TemporalRoad::build(&spec).unwrap();
        // Independent direct sum with the same phase draws.
        let mut rng = Rng::new(4);
        let comps: Vec<(f64, f64)> = (10..=600)
            .map(|m| (m as f64 * 0.05, std::f64::consts::TAU * rng.uniform()))
            .collect();
        let a = 0.002 * (2.0 / comps.len() as f64).sqrt();
        let mut s2 = 0.0;
        let n = 4000;
        for k in 0..n {
            let t = k as f64 * 0.005 + 0.000_37;
            let direct: f64 = comps
                .iter()
                .map(|(f, ph)| a * (std::f64::consts::TAU * f * t + ph).cos())
                .sum();
            let h = r.height_at(t);
            assert!((h - direct).abs() < 2e-5, "t {t}: {h} vs {direct}");
            s2 += h * h;
        }
        let rms = (s2 / n as f64).sqrt();
        assert!((rms / 0.002 - 1.0).abs() < 0.05, "rms {rms}");
        // Periodic with period 1/spacing.
        assert!((r.height_at(3.3) - r.height_at(23.3)).abs() < 1e-12);
    }

    #[test]
    fn drive_road_reads_the_spatial_road_at_the_travelled_distance() {
        let spatial = RoadSpec::new(
            2,
            vec![
                RoadPiece::iso(IsoClass::C, 100.0),
                RoadPiece::Flat { length_m: 500.0 },
            ],
        );
        let road = Road::build(&spatial).unwrap();
        let speed = urbanish();
        let dr = DriveRoad::build(
            &DriveRoadSpec {
                spatial: Some(spatial.clone()),
                temporal: None,
            },
            speed.clone(),
        )
        .unwrap();
        for t in [0.0, 3.3, 10.0, 21.7, 35.0] {
            assert_eq!(dr.height_at(t), road.height_at(speed.distance_at(t)));
        }
        assert_eq!(dr.class_at(1.0), Some(IsoClass::C));
        assert_eq!(dr.class_at(35.0), None);
        let with_sine = DriveRoad::build(
            &DriveRoadSpec {
                spatial: Some(spatial),
                temporal: Some(TemporalRoadSpec::Sine {
                    freq_hz: 2.0,
                    amp_m: 0.01,
                }),
            },
            speed.clone(),
        )
        .unwrap();
        assert_eq!(with_sine.class_at(1.0), None);
        let t = 0.125;
        let expect = road.height_at(speed.distance_at(t)) + 0.01;
        assert!((with_sine.height_at(t) - expect).abs() < 1e-12);
    }

    #[test]
    fn temporal_validation_names_the_field() {
        let name = |s: TemporalRoadSpec| match s.validate() {
            Err(EstimatorError::OutOfRange { name, .. }) => name,
            other => panic!("{other:?}"),
        };
        assert_eq!(
            name(TemporalRoadSpec::Sine {
                freq_hz: -1.0,
                amp_m: 0.1
            }),
            "freq_hz"
        );
        assert_eq!(
            name(TemporalRoadSpec::SteppedChirp {
                freqs_hz: vec![],
                step_s: 1.0,
                amp_m: 0.1
            }),
            "freqs_hz"
        );
        assert_eq!(
            name(TemporalRoadSpec::Multisine {
                f_lo_hz: 0.5,
                f_hi_hz: 30.0,
                spacing_hz: 1e-7,
                rms_m: 0.1,
                seed: 0
            }),
            "spacing_hz"
        );
        assert_eq!(
            name(TemporalRoadSpec::Multisine {
                f_lo_hz: 5.0,
                f_hi_hz: 1.0,
                spacing_hz: 0.1,
                rms_m: 0.1,
                seed: 0
            }),
            "f_hi_hz"
        );
    }
}
