//! International Roughness Index (IRI) of a longitudinal road profile.
//!
//! The IRI is the average rectified suspension stroke rate of a reference quarter car, the
//! **Golden Car**, driven over the profile at 80 km/h, divided by the speed: a slope, reported in
//! m/km (= mm/m). Definition and algorithm: M. W. Sayers, T. D. Gillespie, W. D. O. Paterson,
//! *Guidelines for Conducting and Calibrating Road Roughness Measurements*, World Bank Technical
//! Paper 46 (1986), and M. W. Sayers, *On the Calculation of International Roughness Index from
//! Longitudinal Road Profile*, TRR 1501 (1995); ASTM E1926.
//!
//! # The computation, step by step
//! - **Golden Car** per unit sprung mass: tyre k1 = 653 s⁻², suspension k2 = 63.3 s⁻², damper
//!   c = 6.0 s⁻¹, unsprung mass ratio mu = 0.15; speed V = 80 km/h. States
//!   (z_s, ż_s, z_u, ż_u), input the road under the tyre ([`golden_car`]).
//! - **Slope formulation** (as in the standard): the car is linear, so it is driven with the
//!   profile *slope* and its states are the slopes of the body and axle; the output is
//!   |z_s' − z_u'| (dimensionless, ×1000 = m/km). A constant grade then gives zero IRI.
//! - **Base length** (the tyre's envelope): the slope input of a step is the moving-average slope
//!   (z\[j + b\] − z\[j\]) / (b·dx) over b = max(1, round(0.25 m / dx)) samples, i.e. the slope of
//!   the profile smoothed by a 0.25 m moving average ([`base_samples`]). For dx ≥ 0.25 m there is
//!   no smoothing (b = 1).
//! - **Exact discretisation**: the input is held over each step of dx (time dx/V), so the state
//!   advances exactly by x ← ST·x + PR·s with ST = e^{A·dt} and PR = ∫₀^dt e^{Aτ}dτ·B, computed
//!   once per dx ([`Discretisation::new`], a scaled-and-squared Taylor series of the augmented
//!   5×5 matrix [[A, B], [0, 0]]·dt; checked against the coefficients published in TP 46).
//! - **11 m lead-in**: the state starts at the steady state of the mean slope of the first 11 m,
//!   (z(11 m) − z(0)) / 11 m for both body and axle slopes, rates zero. The accumulation starts at
//!   the first sample: the lead-in only initialises, it is not cut from the result.
//! - **Accumulation**: the IRI of a stretch is the mean of |z_s' − z_u'| over its steps ×1000.
//!
//! # Segments
//! [`IriMeter`] reports the IRI per segment of `segment_m` along the profile, starting at its
//! first sample. Segments are **reporting windows, not restarts**: the car's state runs on across
//! their boundaries (as a profiler reporting every 100 m does), so a segment's value depends a
//! little on the road before it — the lead-in happens once, at the profile's start. A step is
//! counted in the segment holding the centre of its base, x0 + (j + b/2)·dx. The last, partial
//! segment is reported (with its real end) when it covers at least half a segment; a shorter tail
//! is not reported as a segment but is in the whole-profile IRI, and its length is returned in
//! [`IriSummary::unreported_tail_m`] so the caller can say so.
//!
//! # Streaming
//! [`IriMeter::push`] takes one elevation at a time and never allocates: its buffers (the 11 m
//! lead-in and the base-length ring) are sized in [`IriMeter::new`]. [`iri_profile`] is the batch
//! convenience over it.

use nalgebra::{DMatrix, Matrix4, Vector4};

use crate::dsp::expm::expm;
use crate::error::{EstimatorError, Result, check_range};

/// Speed of the IRI's reference quarter car, m/s (80 km/h).
pub const IRI_SPEED_MPS: f64 = 80.0 / 3.6;
/// Base length of the moving average that models the tyre's envelope, m.
pub const BASE_LENGTH_M: f64 = 0.25;
/// Length of profile whose mean slope initialises the car, m.
pub const LEAD_IN_M: f64 = 11.0;
/// Smallest sample interval accepted, m.
pub const MIN_DX_M: f64 = 1e-4;
/// Largest sample interval accepted, m: coarser profiles miss the short wavelengths the IRI
/// weighs (TP 46 recommends at most 0.25 m for the most precise class of measurement).
pub const MAX_DX_M: f64 = 0.3;

/// Golden Car parameters, per unit sprung mass (TP 46).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GoldenCar {
    /// Tyre stiffness / sprung mass, s⁻².
    pub k1: f64,
    /// Suspension stiffness / sprung mass, s⁻².
    pub k2: f64,
    /// Damping / sprung mass, s⁻¹.
    pub c: f64,
    /// Unsprung mass / sprung mass.
    pub mu: f64,
}

/// The Golden Car of the IRI: k1 = 653, k2 = 63.3, c = 6.0, mu = 0.15.
pub const GOLDEN_CAR: GoldenCar = GoldenCar {
    k1: 653.0,
    k2: 63.3,
    c: 6.0,
    mu: 0.15,
};

/// State matrix A and input vector B of the Golden Car, states (z_s, ż_s, z_u, ż_u), input the
/// road height under the tyre (or, in the slope formulation, their slopes and the road slope).
pub fn golden_car() -> (Matrix4<f64>, Vector4<f64>) {
    let GoldenCar { k1, k2, c, mu } = GOLDEN_CAR;
    #[rustfmt::skip]
    let a = Matrix4::new(
        0.0,      1.0,     0.0,              0.0,
        -k2,      -c,      k2,               c,
        0.0,      0.0,     0.0,              1.0,
        k2 / mu,  c / mu,  -(k1 + k2) / mu,  -c / mu,
    );
    (a, Vector4::new(0.0, 0.0, 0.0, k1 / mu))
}

/// Number of samples b of the base length at interval `dx_m`: max(1, round(0.25 m / dx)); the
/// base actually used is b·dx.
pub fn base_samples(dx_m: f64) -> usize {
    ((BASE_LENGTH_M / dx_m).round() as usize).max(1)
}

/// The exact (zero-order-hold) discretisation of the Golden Car for one step of `dx` at 80 km/h.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Discretisation {
    /// State transition matrix ST = e^{A·dx/V}.
    pub st: Matrix4<f64>,
    /// Input vector PR = ∫₀^{dx/V} e^{Aτ} dτ · B.
    pub pr: Vector4<f64>,
}

impl Discretisation {
    /// ST and PR for a step of `dx_m` metres.
    pub fn new(dx_m: f64) -> Result<Discretisation> {
        check_range("dx_m", dx_m, MIN_DX_M, MAX_DX_M, "1e-4 m <= dx <= 0.3 m")?;
        let (a, b) = golden_car();
        let dt = dx_m / IRI_SPEED_MPS;
        let mut m = DMatrix::<f64>::zeros(5, 5);
        m.view_mut((0, 0), (4, 4)).copy_from(&(a * dt));
        m.view_mut((0, 4), (4, 1)).copy_from(&(b * dt));
        let e = expm(&m);
        Ok(Discretisation {
            st: e.fixed_view::<4, 4>(0, 0).into_owned(),
            pr: e.fixed_view::<4, 1>(0, 4).into_owned(),
        })
    }
}

/// The IRI of one reporting segment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IriSegment {
    /// Start of the segment along the profile, m.
    pub start_m: f64,
    /// End of the segment, m (the profile's last sample for a partial last segment).
    pub end_m: f64,
    /// IRI over the segment, m/km.
    pub iri_m_per_km: f64,
}

/// What is left when a profile ends: the whole-profile IRI and the last partial segment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IriSummary {
    /// IRI over the whole profile (every step, the tail included), m/km.
    pub iri_m_per_km: f64,
    /// Length of the profile, first to last sample, m.
    pub length_m: f64,
    /// The last segment when it is partial and covers at least half a segment.
    pub last_segment: Option<IriSegment>,
    /// Length of a partial last segment shorter than half a segment, not reported as a segment
    /// (but counted in [`IriSummary::iri_m_per_km`]), m; 0 when there is none.
    pub unreported_tail_m: f64,
}

/// Streaming IRI of an equally spaced profile: one elevation in at a time, segments out.
#[derive(Debug, Clone)]
pub struct IriMeter {
    disc: Discretisation,
    dx_m: f64,
    x0_m: f64,
    segment_m: f64,
    /// Base length in samples.
    base: usize,
    /// Samples of the lead-in (11 m + 1).
    lead_in: usize,
    /// The first `lead_in` elevations, until the car is initialised.
    lead: Vec<f64>,
    /// The last `base` elevations, ring-indexed by sample number.
    ring: Vec<f64>,
    /// Elevations fed to the car so far.
    fed: u64,
    state: Vector4<f64>,
    initialised: bool,
    /// Segment being accumulated, its sum of |z_s' − z_u'| and step count.
    segment: u64,
    seg_sum: f64,
    seg_steps: u64,
    total_sum: f64,
    total_steps: u64,
}

impl IriMeter {
    /// A meter for a profile sampled every `dx_m` from `x0_m`, reporting every `segment_m`.
    pub fn new(dx_m: f64, x0_m: f64, segment_m: f64) -> Result<IriMeter> {
        let disc = Discretisation::new(dx_m)?;
        if !x0_m.is_finite() {
            return Err(EstimatorError::OutOfRange {
                name: "x0_m",
                value: x0_m,
                expected: "a finite start position",
            });
        }
        check_range("segment_m", segment_m, dx_m, 1e9, "dx <= segment <= 1e9 m")?;
        let base = base_samples(dx_m);
        let lead_in = ((LEAD_IN_M / dx_m).round() as usize).max(base) + 1;
        Ok(IriMeter {
            disc,
            dx_m,
            x0_m,
            segment_m,
            base,
            lead_in,
            lead: Vec::with_capacity(lead_in),
            ring: vec![0.0; base],
            fed: 0,
            state: Vector4::zeros(),
            initialised: false,
            segment: 0,
            seg_sum: 0.0,
            seg_steps: 0,
            total_sum: 0.0,
            total_steps: 0,
        })
    }

    /// Sample interval, m.
    pub fn dx_m(&self) -> f64 {
        self.dx_m
    }

    /// Base length actually used (b·dx), m.
    pub fn base_m(&self) -> f64 {
        self.base as f64 * self.dx_m
    }

    /// Samples needed before the first step: the 11 m lead-in plus one.
    pub fn lead_in_samples(&self) -> usize {
        self.lead_in
    }

    /// Samples pushed so far.
    pub fn samples(&self) -> u64 {
        if self.initialised {
            self.fed
        } else {
            self.lead.len() as u64
        }
    }

    /// Adds the next elevation `z_m` (m, finite); calls `out` for every segment it completes.
    /// Never allocates. A non-finite elevation is refused and leaves the meter unchanged.
    pub fn push(&mut self, z_m: f64, out: &mut impl FnMut(IriSegment)) -> Result<()> {
        if !z_m.is_finite() {
            return Err(EstimatorError::BadSample {
                name: "z_m",
                index: self.samples(),
                value: z_m,
            });
        }
        if self.initialised {
            self.feed(z_m, out);
            return Ok(());
        }
        self.lead.push(z_m);
        if self.lead.len() == self.lead_in {
            let span = (self.lead_in - 1) as f64 * self.dx_m;
            let slope = (self.lead[self.lead_in - 1] - self.lead[0]) / span;
            self.state = Vector4::new(slope, 0.0, slope, 0.0);
            self.initialised = true;
            for i in 0..self.lead_in {
                let z = self.lead[i];
                self.feed(z, out);
            }
        }
        Ok(())
    }

    /// One elevation into the base ring; one step of the car once the base is full.
    fn feed(&mut self, z_m: f64, out: &mut impl FnMut(IriSegment)) {
        let slot = (self.fed % self.base as u64) as usize;
        let behind = self.ring[slot];
        self.ring[slot] = z_m;
        self.fed += 1;
        if self.fed <= self.base as u64 {
            return;
        }
        // Step j uses z[j] and z[j + b]; this sample is z[j + b].
        let j = self.fed - 1 - self.base as u64;
        let slope = (z_m - behind) / self.base_m();
        self.state = self.disc.st * self.state + self.disc.pr * slope;
        let rectified = (self.state[0] - self.state[2]).abs();
        let centre = (j as f64 + 0.5 * self.base as f64) * self.dx_m;
        let segment = (centre / self.segment_m).floor().max(0.0) as u64;
        if segment != self.segment {
            if self.seg_steps > 0 {
                out(self.segment_result(self.x0_m + (self.segment + 1) as f64 * self.segment_m));
            }
            self.segment = segment;
            self.seg_sum = 0.0;
            self.seg_steps = 0;
        }
        self.seg_sum += rectified;
        self.seg_steps += 1;
        self.total_sum += rectified;
        self.total_steps += 1;
    }

    fn segment_result(&self, end_m: f64) -> IriSegment {
        IriSegment {
            start_m: self.x0_m + self.segment as f64 * self.segment_m,
            end_m,
            iri_m_per_km: 1000.0 * self.seg_sum / self.seg_steps as f64,
        }
    }

    /// Ends the profile: the whole-profile IRI and the partial last segment (see the module
    /// notes). Fails when the profile is shorter than the 11 m lead-in.
    pub fn finish(&self) -> Result<IriSummary> {
        if !self.initialised || self.total_steps == 0 {
            let have = self.samples().saturating_sub(1) as f64 * self.dx_m;
            return Err(EstimatorError::NotEnoughData(format!(
                "the profile covers {have} m ({} samples at {} m); the IRI needs at least the {LEAD_IN_M} m lead-in ({} samples)",
                self.samples(),
                self.dx_m,
                self.lead_in
            )));
        }
        let length_m = (self.fed - 1) as f64 * self.dx_m;
        let end_m = self.x0_m + length_m;
        let start_m = self.x0_m + self.segment as f64 * self.segment_m;
        let covered = end_m - start_m;
        let (last_segment, unreported_tail_m) = if self.seg_steps == 0 {
            (None, 0.0)
        } else if covered >= 0.5 * self.segment_m - 1e-9 * self.segment_m {
            (Some(self.segment_result(end_m)), 0.0)
        } else {
            (None, covered.max(0.0))
        };
        Ok(IriSummary {
            iri_m_per_km: 1000.0 * self.total_sum / self.total_steps as f64,
            length_m,
            last_segment,
            unreported_tail_m,
        })
    }
}

/// IRI of a whole profile: the segments (the partial last one included when it covers at least
/// half a segment) and the summary.
#[derive(Debug, Clone, PartialEq)]
pub struct IriReport {
    /// Per-segment IRI, in order.
    pub segments: Vec<IriSegment>,
    /// Whole-profile IRI and the tail.
    pub summary: IriSummary,
}

/// Batch IRI of the elevations `z_m` sampled every `dx_m` from `x0_m`, per `segment_m`.
pub fn iri_profile(z_m: &[f64], dx_m: f64, x0_m: f64, segment_m: f64) -> Result<IriReport> {
    let mut meter = IriMeter::new(dx_m, x0_m, segment_m)?;
    let mut segments = Vec::with_capacity((z_m.len() as f64 * dx_m / segment_m) as usize + 2);
    for &z in z_m {
        meter.push(z, &mut |s| segments.push(s))?;
    }
    let summary = meter.finish()?;
    segments.extend(summary.last_segment);
    Ok(IriReport { segments, summary })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn iri_series_exponential_matches_nalgebra_pade() {
        for dx in [MIN_DX_M, 0.01, 0.05, 0.1, 0.25, MAX_DX_M] {
            let d = Discretisation::new(dx).unwrap();
            let (a, b) = golden_car();
            let st = (a * (dx / IRI_SPEED_MPS)).exp();
            assert!((d.st - st).abs().max() < 1e-12 * st.abs().max(), "dx {dx}");
            // PR = A⁻¹ (ST − I) B, A being invertible.
            let pr = a.try_inverse().unwrap() * (st - Matrix4::identity()) * b;
            assert!((d.pr - pr).abs().max() < 1e-9 * pr.abs().max(), "dx {dx}");
        }
    }

    #[test]
    fn iri_of_a_constant_grade_is_zero() {
        let dx = 0.05;
        let z: Vec<f64> = (0..4001).map(|i| 0.02 * i as f64 * dx - 1.0).collect();
        let r = iri_profile(&z, dx, 0.0, 50.0).unwrap();
        assert_eq!(r.segments.len(), 4);
        assert!(r.summary.iri_m_per_km.abs() < 1e-9, "{r:?}");
    }

    #[test]
    fn iri_segments_tile_the_profile_and_average_to_the_whole() {
        // 230 m at 0.25 m: segments 0-100, 100-200, and a 30 m tail (< half): not reported.
        let dx = 0.25;
        let z: Vec<f64> = (0..=920)
            .map(|i| {
                let x = i as f64 * dx;
                0.003 * (x / 3.1).sin() + 0.002 * (x / 0.7).cos()
            })
            .collect();
        let r = iri_profile(&z, dx, 5.0, 100.0).unwrap();
        let starts: Vec<(f64, f64)> = r.segments.iter().map(|s| (s.start_m, s.end_m)).collect();
        assert_eq!(starts, [(5.0, 105.0), (105.0, 205.0)]);
        assert!((r.summary.unreported_tail_m - 30.0).abs() < 1e-9);
        assert!((r.summary.length_m - 230.0).abs() < 1e-9);
        // 260 m: the 60 m tail is reported with its real end.
        let z2: Vec<f64> = (0..=1040).map(|i| z[i % 900]).collect();
        let r2 = iri_profile(&z2, dx, 0.0, 100.0).unwrap();
        let last = r2.segments.last().unwrap();
        assert_eq!((last.start_m, last.end_m), (200.0, 260.0));
        assert_eq!(r2.summary.unreported_tail_m, 0.0);
        // Whole = step-weighted mean of the segments (steps: 400, 400, 240).
        let whole = (400.0 * r2.segments[0].iri_m_per_km
            + 400.0 * r2.segments[1].iri_m_per_km
            + 240.0 * last.iri_m_per_km)
            / 1040.0;
        assert!((whole / r2.summary.iri_m_per_km - 1.0).abs() < 1e-12);
    }

    #[test]
    fn iri_refuses_short_profiles_bad_samples_and_intervals() {
        let dx = 0.25;
        let short = vec![0.0; 44]; // 10.75 m < 11 m
        let e = iri_profile(&short, dx, 0.0, 100.0).unwrap_err().to_string();
        assert!(e.contains("lead-in"), "{e}");
        let mut m = IriMeter::new(dx, 0.0, 100.0).unwrap();
        m.push(0.0, &mut |_| {}).unwrap();
        let e = m.push(f64::NAN, &mut |_| {}).unwrap_err().to_string();
        assert!(e.contains("z_m[1]"), "{e}");
        assert_eq!(m.samples(), 1);
        assert!(IriMeter::new(0.5, 0.0, 100.0).is_err());
        assert!(IriMeter::new(0.0, 0.0, 100.0).is_err());
        assert!(IriMeter::new(0.1, 0.0, 0.0).is_err());
        assert!(IriMeter::new(0.1, f64::NAN, 100.0).is_err());
    }

    #[test]
    fn iri_base_length_is_the_nearest_multiple_of_dx() {
        assert_eq!(base_samples(0.25), 1);
        assert_eq!(base_samples(0.3), 1);
        assert_eq!(base_samples(0.1), 3); // round(2.5) = 3: 0.3 m, as NINT in TP 46's program
        assert_eq!(base_samples(0.05), 5);
        assert_eq!(base_samples(0.001), 250);
    }
}
