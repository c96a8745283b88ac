//! Butterworth low-pass (and a first-order DC blocker), coefficients kept apart from state.
//!
//! Used to pre-filter both signals of the ARX identification (docs/paper.md #13: plain least squares is
//! biased under sensor noise; the same low-pass on u and y keeps the ARX relation and removes
//! most of the noise).
//!
//! Design: the analog Butterworth prototype of order n has poles on the unit circle at angles
//! π(2k + n + 1)/(2n); the cutoff is pre-warped (ω_a = 2·fs·tan(π·fc/fs)) so that the digital
//! filter is exactly −3 dB at `cutoff_hz`, and each conjugate pair becomes one biquad through
//! the bilinear transform (an odd order adds one first-order section). Sections are run in
//! transposed direct form II. Coefficients ([`ButterworthLowpass`]) are immutable and `Copy`;
//! the delay line ([`CascadeState`]) is separate (design apart from state), so a retune can keep or reset
//! the state deliberately.

use crate::dsp::poly::C64;
use crate::error::{EstimatorError, Result, check_range};

/// Highest supported order (4 biquads).
pub const MAX_ORDER: usize = 8;
const MAX_SECTIONS: usize = MAX_ORDER / 2;

/// One second-order section y = (b0 + b1 z⁻¹ + b2 z⁻²)/(1 + a1 z⁻¹ + a2 z⁻²) x.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Biquad {
    /// Numerator b0, b1, b2.
    pub b: [f64; 3],
    /// Denominator a1, a2 (a0 = 1).
    pub a: [f64; 2],
}

impl Biquad {
    const IDENTITY: Biquad = Biquad {
        b: [1.0, 0.0, 0.0],
        a: [0.0, 0.0],
    };

    /// Frequency response at the normalised angular frequency ω (rad/sample).
    pub fn response(&self, w: f64) -> C64 {
        let zi = C64::from_polar(1.0, -w);
        let zi2 = zi * zi;
        (self.b[0] + zi * self.b[1] + zi2 * self.b[2]) / (1.0 + zi * self.a[0] + zi2 * self.a[1])
    }

    /// Second-order low-pass section by the bilinear transform with pre-warping: cutoff
    /// `f_over_fs` (fraction of the sample rate, < 0.5) and quality factor `q` (1/√2 =
    /// Butterworth).
    pub fn lowpass(f_over_fs: f64, q: f64) -> Biquad {
        let (k, norm, a) = Self::prewarped_poles(f_over_fs, q);
        let b0 = k * k * norm;
        Biquad {
            b: [b0, 2.0 * b0, b0],
            a,
        }
    }

    /// Second-order high-pass section, the counterpart of [`Biquad::lowpass`].
    pub fn highpass(f_over_fs: f64, q: f64) -> Biquad {
        let (_, norm, a) = Self::prewarped_poles(f_over_fs, q);
        Biquad {
            b: [norm, -2.0 * norm, norm],
            a,
        }
    }

    fn prewarped_poles(f_over_fs: f64, q: f64) -> (f64, f64, [f64; 2]) {
        let k = (std::f64::consts::PI * f_over_fs).tan();
        let norm = 1.0 / (1.0 + k / q + k * k);
        (
            k,
            norm,
            [2.0 * (k * k - 1.0) * norm, (1.0 - k / q + k * k) * norm],
        )
    }

    /// |H|² at the normalised angular frequency ω (rad/sample).
    pub fn power(&self, w: f64) -> f64 {
        self.response(w).norm_sqr()
    }

    /// Filters a whole signal from a zero state (construction-time use; allocates).
    pub fn filter_slice(&self, x: &[f64]) -> Vec<f64> {
        let mut s = [0.0; 2];
        x.iter().map(|&v| self.process(&mut s, v)).collect()
    }

    /// One sample through the section in transposed direct form II, with delay line `s`.
    #[inline]
    pub fn process(&self, s: &mut [f64; 2], x: f64) -> f64 {
        let y = self.b[0] * x + s[0];
        s[0] = self.b[1] * x - self.a[0] * y + s[1];
        s[1] = self.b[2] * x - self.a[1] * y;
        y
    }

    /// State for which a constant input `x` gives a constant output (DC gain · x).
    fn steady_state(&self, x: f64) -> [f64; 2] {
        let g = (self.b[0] + self.b[1] + self.b[2]) / (1.0 + self.a[0] + self.a[1]);
        let y = g * x;
        let s1 = self.b[2] * x - self.a[1] * y;
        let s0 = self.b[1] * x - self.a[0] * y + s1;
        [s0, s1]
    }
}

/// Coefficients of a Butterworth low-pass (a cascade of biquads).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ButterworthLowpass {
    sections: [Biquad; MAX_SECTIONS],
    n_sections: usize,
    order: usize,
    cutoff_hz: f64,
    sample_rate_hz: f64,
}

/// Delay line of a biquad cascade (two values per section).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CascadeState {
    s: [[f64; 2]; MAX_SECTIONS],
}

impl ButterworthLowpass {
    /// Designs an `order`-th order (1..=8) low-pass with −3 dB at `cutoff_hz`
    /// (0 < cutoff < fs/2), for samples at `sample_rate_hz`.
    pub fn design(order: usize, cutoff_hz: f64, sample_rate_hz: f64) -> Result<Self> {
        if order == 0 || order > MAX_ORDER {
            return Err(EstimatorError::OutOfRange {
                name: "filter order",
                value: order as f64,
                expected: "1 ..= 8",
            });
        }
        check_range("sample_rate_hz", sample_rate_hz, 1e-6, 1e9, "> 0 Hz")?;
        let nyq = 0.5 * sample_rate_hz;
        if !(cutoff_hz.is_finite() && cutoff_hz > 0.0 && cutoff_hz < 0.999 * nyq) {
            return Err(EstimatorError::OutOfRange {
                name: "cutoff_hz",
                value: cutoff_hz,
                expected: "0 < cutoff < 0.999 · sample_rate / 2",
            });
        }
        let k = (std::f64::consts::PI * cutoff_hz / sample_rate_hz).tan();
        let mut sections = [Biquad::IDENTITY; MAX_SECTIONS];
        let n_pairs = order / 2;
        for (i, sec) in sections.iter_mut().enumerate().take(n_pairs) {
            // Pole pair angle from the negative real axis: (2i+1)π/(2n); 1/Q = 2 sin(..).
            let theta = (2 * i + 1) as f64 * std::f64::consts::PI / (2 * order) as f64;
            *sec = Biquad::lowpass(cutoff_hz / sample_rate_hz, 0.5 / theta.sin());
        }
        let mut n_sections = n_pairs;
        if order % 2 == 1 {
            let b0 = k / (1.0 + k);
            sections[n_pairs] = Biquad {
                b: [b0, b0, 0.0],
                a: [(k - 1.0) / (k + 1.0), 0.0],
            };
            n_sections += 1;
        }
        Ok(ButterworthLowpass {
            sections,
            n_sections,
            order,
            cutoff_hz,
            sample_rate_hz,
        })
    }

    /// Filter order.
    pub fn order(&self) -> usize {
        self.order
    }

    /// −3 dB frequency, Hz.
    pub fn cutoff_hz(&self) -> f64 {
        self.cutoff_hz
    }

    /// The biquad sections in use.
    pub fn sections(&self) -> &[Biquad] {
        &self.sections[..self.n_sections]
    }

    /// Complex frequency response at `freq_hz`.
    pub fn response(&self, freq_hz: f64) -> C64 {
        let w = std::f64::consts::TAU * freq_hz / self.sample_rate_hz;
        self.sections()
            .iter()
            .fold(C64::new(1.0, 0.0), |acc, s| acc * s.response(w))
    }

    /// One sample through the cascade. Allocation-free.
    #[inline]
    pub fn process(&self, state: &mut CascadeState, x: f64) -> f64 {
        let mut v = x;
        for (sec, s) in self.sections[..self.n_sections]
            .iter()
            .zip(state.s.iter_mut())
        {
            v = sec.process(s, v);
        }
        v
    }

    /// The state in which a constant input `x` has been applied forever (no start-up step).
    pub fn steady_state(&self, x: f64) -> CascadeState {
        let mut st = CascadeState::default();
        let mut v = x;
        for (sec, s) in self.sections().iter().zip(st.s.iter_mut()) {
            *s = sec.steady_state(v);
            let g = (sec.b[0] + sec.b[1] + sec.b[2]) / (1.0 + sec.a[0] + sec.a[1]);
            v *= g;
        }
        st
    }

    /// Filters a whole slice, starting in the steady state of its first sample (so that a
    /// non-zero offset does not ring). Non-finite samples are passed through the filter as-is;
    /// callers split the data at gaps first (see [`identify_arx`](crate::identify::identify_arx)).
    pub fn filter_slice(&self, x: &[f64]) -> Vec<f64> {
        let mut st = match x.first() {
            Some(&x0) if x0.is_finite() => self.steady_state(x0),
            _ => CascadeState::default(),
        };
        x.iter().map(|&v| self.process(&mut st, v)).collect()
    }
}

/// Coefficients plus state, for callers that want a single value with `process(&mut self, x)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LowpassFilter {
    /// The coefficients.
    pub coeffs: ButterworthLowpass,
    /// The delay line.
    pub state: CascadeState,
}

impl LowpassFilter {
    /// A filter at rest.
    pub fn new(coeffs: ButterworthLowpass) -> Self {
        LowpassFilter {
            coeffs,
            state: CascadeState::default(),
        }
    }

    /// One sample. Allocation-free.
    #[inline]
    pub fn process(&mut self, x: f64) -> f64 {
        self.coeffs.process(&mut self.state, x)
    }

    /// Resets the delay line to the steady state of a constant input `x` (0 = at rest).
    pub fn reset_to(&mut self, x: f64) {
        self.state = self.coeffs.steady_state(x);
    }
}

/// First-order DC blocker (high-pass) y(k) = g·(x(k) − x(k−1)) + p·y(k−1), −3 dB at `cutoff_hz`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DcBlocker {
    pole: f64,
    gain: f64,
    x1: f64,
    y1: f64,
}

impl DcBlocker {
    /// Bilinear design of the first-order high-pass s/(s + ω_c), pre-warped at `cutoff_hz`.
    pub fn design(cutoff_hz: f64, sample_rate_hz: f64) -> Result<Self> {
        check_range("sample_rate_hz", sample_rate_hz, 1e-6, 1e9, "> 0 Hz")?;
        if !(cutoff_hz.is_finite() && cutoff_hz > 0.0 && cutoff_hz < 0.499 * sample_rate_hz) {
            return Err(EstimatorError::OutOfRange {
                name: "cutoff_hz",
                value: cutoff_hz,
                expected: "0 < cutoff < 0.499 · sample_rate",
            });
        }
        let k = (std::f64::consts::PI * cutoff_hz / sample_rate_hz).tan();
        Ok(DcBlocker {
            pole: (1.0 - k) / (1.0 + k),
            gain: 1.0 / (1.0 + k),
            x1: 0.0,
            y1: 0.0,
        })
    }

    /// One sample. Allocation-free.
    #[inline]
    pub fn process(&mut self, x: f64) -> f64 {
        let y = self.gain * (x - self.x1) + self.pole * self.y1;
        self.x1 = x;
        self.y1 = y;
        y
    }

    /// |H| at `freq_hz` for sample rate `sample_rate_hz`.
    pub fn magnitude(&self, freq_hz: f64, sample_rate_hz: f64) -> f64 {
        let zi = C64::from_polar(1.0, -std::f64::consts::TAU * freq_hz / sample_rate_hz);
        (self.gain * (1.0 - zi) / (1.0 - zi * self.pole)).norm()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    /// |H(f)| of the digital Butterworth: 1/sqrt(1 + (tan(πf/fs)/tan(πfc/fs))^(2n)).
    fn analytic_mag(order: usize, fc: f64, fs: f64, f: f64) -> f64 {
        let r = (std::f64::consts::PI * f / fs).tan() / (std::f64::consts::PI * fc / fs).tan();
        1.0 / (1.0 + r.powi(2 * order as i32)).sqrt()
    }

    #[test]
    fn gain_matches_analytic_butterworth_for_all_orders() {
        let fs = 200.0;
        for order in 1..=MAX_ORDER {
            for &fc in &[1.0, 10.0, 45.0] {
                let lp = ButterworthLowpass::design(order, fc, fs).unwrap();
                assert!((lp.response(0.0).norm() - 1.0).abs() < 1e-12);
                let db = 20.0 * lp.response(fc).norm().log10();
                assert!((db + 3.0103).abs() < 1e-6, "order {order} fc {fc}: {db} dB");
                for &f in &[0.3, 3.0, 17.0, 60.0, 99.0] {
                    let got = lp.response(f).norm();
                    let want = analytic_mag(order, fc, fs, f);
                    assert!(
                        (got - want).abs() < 1e-9,
                        "order {order} f {f}: {got} vs {want}"
                    );
                }
            }
        }
    }

    #[test]
    fn time_domain_gain_matches_response() {
        let fs = 200.0;
        let lp = ButterworthLowpass::design(4, 10.0, fs).unwrap();
        for &f in &[2.0, 10.0, 20.0] {
            let x: Vec<f64> = (0..4000)
                .map(|k| (std::f64::consts::TAU * f * k as f64 / fs).sin())
                .collect();
            let y = lp.filter_slice(&x);
            let rms = |v: &[f64]| (v.iter().map(|a| a * a).sum::<f64>() / v.len() as f64).sqrt();
            let g = rms(&y[2000..]) / rms(&x[2000..]);
            assert!((g - lp.response(f).norm()).abs() < 2e-3, "f {f}: {g}");
        }
        // Steady-state start: a constant passes without a transient.
        let y = lp.filter_slice(&[3.0; 50]);
        assert!(y.iter().all(|v| (v - 3.0).abs() < 1e-12));
        let mut f = LowpassFilter::new(lp);
        f.reset_to(0.0);
        assert_eq!(f.process(0.0), 0.0);
    }

    #[test]
    fn design_rejects_bad_parameters() {
        assert!(ButterworthLowpass::design(0, 10.0, 200.0).is_err());
        assert!(ButterworthLowpass::design(9, 10.0, 200.0).is_err());
        assert!(ButterworthLowpass::design(4, 100.0, 200.0).is_err());
        assert!(ButterworthLowpass::design(4, f64::NAN, 200.0).is_err());
        assert!(ButterworthLowpass::design(4, 10.0, 0.0).is_err());
    }

    #[test]
    fn dc_blocker_removes_offset() {
        let mut hp = DcBlocker::design(0.5, 200.0).unwrap();
        assert!((hp.magnitude(0.5, 200.0) - 0.5f64.sqrt()).abs() < 1e-9);
        assert!(hp.magnitude(0.0, 200.0) < 1e-12);
        let mut last = 1.0;
        for _ in 0..4000 {
            last = hp.process(5.0);
        }
        assert!(last.abs() < 1e-9);
    }
}
