//! Power spectral densities: windowed periodogram, Welch's method, and the ISO 8608 Gd(n0) fit.
//!
//! Off the per-sample path (these allocate): used to score drives, to check the roads the
//! simulator generates, and as the reference the paper's running estimate (eqs. 21–23) is
//! compared against.
//!
//! # Conventions
//! - **One-sided density.** Bins `k = 0 ..= N/2` at `k·fs/N`; every bin except DC (and Nyquist
//!   for even `N`) carries twice the two-sided value, so `Σ density·Δf` over the returned bins
//!   equals the (window-weighted) mean square of the detrended signal, i.e. its variance. For a
//!   rectangular window this is Parseval exactly; with a window it is `Σ(x·w)²/Σw²`.
//! - **Units.** `fs` is samples per unit of the independent variable: for a temporal signal in
//!   metres sampled in Hz the density is m²/Hz; for a spatial profile sampled per metre it is
//!   m²/(cycles/m) = m³, ISO 8608's Gd(n).
//! - **Scaling.** `density_k = c_k · |Σ x_n w_n e^{-2πikn/N}|² / (fs · Σ w_n²)` with `c_k = 2`
//!   except `c_0 = c_{N/2} = 1` ("density" scaling of scipy/Matlab, so a window costs no power).
//! - **Window.** Hann is the *periodic* Hann `0.5 − 0.5 cos(2πn/N)` (the DFT-even form used for
//!   spectral estimation); its sidelobes fall as 1/k³, steep enough for ISO roads (n^-2).
//! - **Welch.** Segments of `segment_len` samples stepping by `segment_len − overlap`, each
//!   detrended and windowed, periodograms averaged; a tail shorter than a segment is dropped.

use rustfft::FftPlanner;
use rustfft::num_complex::Complex;

use crate::error::{EstimatorError, Result, check_range};
use crate::iso8608::N0_CYCLES_PER_M;

/// Data window applied to each segment before its DFT.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Window {
    /// No window (boxcar): exact Parseval, strong leakage.
    Rectangular,
    /// Periodic Hann window.
    #[default]
    Hann,
}

impl Window {
    /// The window's `n` coefficients.
    pub fn coefficients(self, n: usize) -> Vec<f64> {
        match self {
            Window::Rectangular => vec![1.0; n],
            Window::Hann => (0..n)
                .map(|i| 0.5 - 0.5 * (std::f64::consts::TAU * i as f64 / n as f64).cos())
                .collect(),
        }
    }
}

/// What is removed from each segment before windowing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Detrend {
    /// Nothing: the DC bin keeps the segment's mean.
    None,
    /// The segment's mean (a road profile's height offset is not roughness).
    #[default]
    Mean,
}

/// A one-sided spectral density on evenly spaced bins.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Spectrum {
    /// Bin frequencies, cycles per unit of the independent variable (Hz or cycles/m), from 0.
    pub freq: Vec<f64>,
    /// One-sided density at each bin, units² per (cycles per unit).
    pub density: Vec<f64>,
    /// Number of segments averaged (1 for a periodogram).
    pub segments: usize,
}

impl Spectrum {
    /// Bin spacing Δf (0 for fewer than two bins).
    pub fn bin_width(&self) -> f64 {
        if self.freq.len() >= 2 {
            self.freq[1] - self.freq[0]
        } else {
            0.0
        }
    }

    /// Σ density·Δf over all bins: the signal's (window-weighted) variance.
    pub fn integral(&self) -> f64 {
        self.density.iter().sum::<f64>() * self.bin_width()
    }

    /// Σ density·Δf over the bins with `lo <= f <= hi`.
    pub fn band_power(&self, lo: f64, hi: f64) -> f64 {
        let df = self.bin_width();
        self.freq
            .iter()
            .zip(&self.density)
            .filter(|(f, _)| **f >= lo && **f <= hi)
            .map(|(_, d)| d * df)
            .sum()
    }

    /// The spatial density of a temporal one taken at constant speed `v_mps`: n = f/v
    /// (cycles/m) and Gd(n) = G(f)·v (m³), so that power per band is preserved.
    pub fn temporal_to_spatial(&self, v_mps: f64) -> Result<Spectrum> {
        check_range("v_mps", v_mps, 1e-6, 1e4, "0 < v <= 1e4 m/s")?;
        Ok(Spectrum {
            freq: self.freq.iter().map(|f| f / v_mps).collect(),
            density: self.density.iter().map(|g| g * v_mps).collect(),
            segments: self.segments,
        })
    }
}

/// Settings of Welch's method.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WelchSettings {
    /// Samples per segment (≥ 2); the bin width is `fs / segment_len`.
    pub segment_len: usize,
    /// Samples shared by consecutive segments (`< segment_len`); half a segment is usual for Hann.
    pub overlap: usize,
    /// Window applied to each segment.
    pub window: Window,
    /// Detrending of each segment.
    pub detrend: Detrend,
}

impl WelchSettings {
    /// Hann window, 50 % overlap, mean removed, `segment_len` samples per segment.
    pub fn new(segment_len: usize) -> WelchSettings {
        WelchSettings {
            segment_len,
            overlap: segment_len / 2,
            window: Window::Hann,
            detrend: Detrend::Mean,
        }
    }

    /// Checks `segment_len >= 2` and `overlap < segment_len`, naming the bad field.
    pub fn validate(&self) -> Result<()> {
        if self.segment_len < 2 {
            return Err(EstimatorError::OutOfRange {
                name: "segment_len",
                value: self.segment_len as f64,
                expected: "at least 2 samples",
            });
        }
        if self.overlap >= self.segment_len {
            return Err(EstimatorError::OutOfRange {
                name: "overlap",
                value: self.overlap as f64,
                expected: "overlap < segment_len",
            });
        }
        Ok(())
    }
}

/// One-sided windowed periodogram of the whole of `x`, sampled at `fs` per unit.
pub fn periodogram(x: &[f64], fs: f64, window: Window, detrend: Detrend) -> Result<Spectrum> {
    let settings = WelchSettings {
        segment_len: x.len(),
        overlap: 0,
        window,
        detrend,
    };
    welch(x, fs, &settings)
}

/// Welch's averaged periodogram of `x`, sampled at `fs` per unit.
///
/// Errors: bad settings or `fs`, a non-finite sample, or fewer samples than one segment.
pub fn welch(x: &[f64], fs: f64, settings: &WelchSettings) -> Result<Spectrum> {
    check_range("fs", fs, 1e-9, 1e12, "0 < fs <= 1e12 samples per unit")?;
    settings.validate()?;
    let len = settings.segment_len;
    if x.len() < len {
        return Err(EstimatorError::NotEnoughData(format!(
            "{} samples for a segment of {len}",
            x.len()
        )));
    }
    if x.iter().any(|v| !v.is_finite()) {
        return Err(EstimatorError::NotEnoughData(
            "non-finite sample in the PSD input".into(),
        ));
    }
    let w = settings.window.coefficients(len);
    let w_energy: f64 = w.iter().map(|c| c * c).sum();
    let step = len - settings.overlap;
    let segments = 1 + (x.len() - len) / step;
    let fft = FftPlanner::<f64>::new().plan_fft_forward(len);
    let n_bins = len / 2 + 1;
    let mut acc = vec![0.0; n_bins];
    let mut buf = vec![Complex::new(0.0, 0.0); len];
    for s in 0..segments {
        let seg = &x[s * step..s * step + len];
        let mean = match settings.detrend {
            Detrend::None => 0.0,
            Detrend::Mean => seg.iter().sum::<f64>() / len as f64,
        };
        for ((b, &v), &c) in buf.iter_mut().zip(seg).zip(&w) {
            *b = Complex::new((v - mean) * c, 0.0);
        }
        fft.process(&mut buf);
        for (a, b) in acc.iter_mut().zip(&buf) {
            *a += b.norm_sqr();
        }
    }
    let scale = 1.0 / (fs * w_energy * segments as f64);
    let density = acc
        .iter()
        .enumerate()
        .map(|(k, a)| {
            // DC and (even N) Nyquist have no mirror image in the negative frequencies.
            let one_sided = if k == 0 || (len.is_multiple_of(2) && k == len / 2) {
                1.0
            } else {
                2.0
            };
            a * scale * one_sided
        })
        .collect();
    let freq = (0..n_bins).map(|k| k as f64 * fs / len as f64).collect();
    Ok(Spectrum {
        freq,
        density,
        segments,
    })
}

/// How the bins of a Gd(n0) fit are weighted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FitWeighting {
    /// Every bin counts once. For FFT bins (evenly spaced in n) this favours the upper part of
    /// the band, where there are many bins and each has the same statistical spread; it is the
    /// minimum-variance choice for a Welch estimate, and the default.
    #[default]
    PerBin,
    /// Each bin weighted by its width in log n, Δn/n (bins assumed evenly spaced): every octave
    /// counts the same, but the few lowest bins (most variable, most leakage-prone) weigh most.
    PerLogFrequency,
}

/// Gd(n0) (m³) of ISO 8608's simplified spectrum Gd(n) = Gd(n0)·(n/n0)^-2 fitted to `gd` (m³)
/// at spatial frequencies `n_cycles_per_m`, using the bins inside `band` (inclusive), per-bin
/// weighting. See [`fit_gd_n0_weighted`].
pub fn fit_gd_n0(n_cycles_per_m: &[f64], gd: &[f64], band: (f64, f64)) -> Option<f64> {
    fit_gd_n0_weighted(n_cycles_per_m, gd, band, FitWeighting::PerBin)
}

/// Gd(n0) with w = 2 fixed, by least squares in log: with w fixed the only unknown is
/// log Gd(n0), whose least-squares value is the weighted mean of log(Gd(n)·(n/n0)²) over the
/// bins in `band`. Bins with a non-positive or non-finite n or Gd are skipped; `None` when no bin
/// is left.
///
/// A log average of a raw periodogram is biased low (the log of a χ²₂ variable averages
/// −γ ≈ −0.58, a factor 0.56); average first (Welch, ≥ 10 segments keeps this to a few per cent).
pub fn fit_gd_n0_weighted(
    n_cycles_per_m: &[f64],
    gd: &[f64],
    band: (f64, f64),
    weighting: FitWeighting,
) -> Option<f64> {
    let (mut sum_w, mut sum_wy) = (0.0, 0.0);
    for (&n, &g) in n_cycles_per_m.iter().zip(gd) {
        let usable = n.is_finite() && g.is_finite() && n > 0.0 && g > 0.0;
        if !usable || n < band.0 || n > band.1 {
            continue;
        }
        let weight = match weighting {
            FitWeighting::PerBin => 1.0,
            FitWeighting::PerLogFrequency => 1.0 / n,
        };
        sum_w += weight;
        sum_wy += weight * (g.ln() + 2.0 * (n / N0_CYCLES_PER_M).ln());
    }
    if sum_w > 0.0 {
        let gd_n0 = (sum_wy / sum_w).exp();
        gd_n0.is_finite().then_some(gd_n0)
    } else {
        None
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::iso8608::IsoClass;
    use crate::sim::rng::Rng;

    fn rel(a: f64, b: f64) -> f64 {
        (a - b).abs() / b.abs()
    }

    /// Naive O(N²) Welch estimate with the same conventions, as an independent reference.
    fn naive_welch(x: &[f64], fs: f64, s: &WelchSettings) -> Vec<f64> {
        let len = s.segment_len;
        let w: Vec<f64> = (0..len)
            .map(|i| match s.window {
                Window::Rectangular => 1.0,
                Window::Hann => (std::f64::consts::PI * i as f64 / len as f64).sin().powi(2),
            })
            .collect();
        let u: f64 = w.iter().map(|c| c * c).sum();
        let step = len - s.overlap;
        let k_seg = 1 + (x.len() - len) / step;
        let mut out = vec![0.0; len / 2 + 1];
        for seg in 0..k_seg {
            let d = &x[seg * step..seg * step + len];
            let mean = if s.detrend == Detrend::Mean {
                d.iter().sum::<f64>() / len as f64
            } else {
                0.0
            };
            for (k, o) in out.iter_mut().enumerate() {
                let (mut re, mut im) = (0.0, 0.0);
                for (i, (&v, &c)) in d.iter().zip(&w).enumerate() {
                    let ph = -std::f64::consts::TAU * (k * i) as f64 / len as f64;
                    re += (v - mean) * c * ph.cos();
                    im += (v - mean) * c * ph.sin();
                }
                let two = if k == 0 || (len.is_multiple_of(2) && k == len / 2) {
                    1.0
                } else {
                    2.0
                };
                *o += two * (re * re + im * im) / (fs * u * k_seg as f64);
            }
        }
        out
    }

    #[test]
    fn sinusoid_integrates_to_half_amplitude_squared() {
        let (fs, amp) = (200.0, 0.03);
        let x: Vec<f64> = (0..4000)
            .map(|i| amp * (std::f64::consts::TAU * 7.3 * i as f64 / fs + 0.4).sin() + 0.01)
            .collect();
        for window in [Window::Rectangular, Window::Hann] {
            let p = periodogram(&x, fs, window, Detrend::Mean).unwrap();
            let var = amp * amp / 2.0;
            assert!(rel(p.integral(), var) < 2e-3, "{window:?} {}", p.integral());
            // The power sits at 7.3 Hz.
            assert!(rel(p.band_power(6.5, 8.0), var) < 1e-2, "{window:?}");
        }
        let w = welch(&x, fs, &WelchSettings::new(512)).unwrap();
        assert!(
            rel(w.integral(), amp * amp / 2.0) < 1e-2,
            "{}",
            w.integral()
        );
        // Rectangular window, whole cycles: Parseval holds exactly.
        let y: Vec<f64> = (0..400)
            .map(|i| amp * (std::f64::consts::TAU * 5.0 * i as f64 / fs).cos())
            .collect();
        let p = periodogram(&y, fs, Window::Rectangular, Detrend::None).unwrap();
        let mean_square = y.iter().map(|v| v * v).sum::<f64>() / y.len() as f64;
        assert!(rel(p.integral(), mean_square) < 1e-12);
    }

    #[test]
    fn white_noise_is_flat_at_two_sigma_squared_over_fs() {
        let (fs, sigma) = (200.0, 0.5);
        let mut rng = Rng::new(5);
        let x: Vec<f64> = (0..200_000).map(|_| sigma * rng.gaussian()).collect();
        let w = welch(&x, fs, &WelchSettings::new(256)).unwrap();
        let expected = sigma * sigma / (fs / 2.0);
        // Interior bins: mean within 2 %, and no band of 8 bins off by more than 15 %.
        let interior = &w.density[2..w.density.len() - 2];
        let mean = interior.iter().sum::<f64>() / interior.len() as f64;
        assert!(rel(mean, expected) < 0.02, "{mean} vs {expected}");
        for chunk in interior.chunks(8) {
            let m = chunk.iter().sum::<f64>() / chunk.len() as f64;
            assert!(rel(m, expected) < 0.15, "{m} vs {expected}");
        }
        assert!(rel(w.integral(), sigma * sigma) < 0.02);
    }

    #[test]
    fn welch_matches_a_direct_dft() {
        let mut rng = Rng::new(9);
        let x: Vec<f64> = (0..300)
            .map(|i| (i as f64 * 0.37).sin() + 0.3 * rng.gaussian() + 2.0)
            .collect();
        let cases = [
            WelchSettings::new(64),
            WelchSettings {
                segment_len: 45,
                overlap: 10,
                window: Window::Rectangular,
                detrend: Detrend::None,
            },
            WelchSettings {
                segment_len: 300,
                overlap: 0,
                window: Window::Hann,
                detrend: Detrend::Mean,
            },
        ];
        for s in cases {
            let fast = welch(&x, 50.0, &s).unwrap();
            let slow = naive_welch(&x, 50.0, &s);
            assert_eq!(fast.density.len(), slow.len());
            let peak = slow.iter().cloned().fold(0.0, f64::max);
            for (a, b) in fast.density.iter().zip(&slow) {
                assert!((a - b).abs() <= 1e-9 * peak, "{s:?}: {a} vs {b}");
            }
            assert!((fast.bin_width() - 50.0 / s.segment_len as f64).abs() < 1e-12);
        }
    }

    #[test]
    fn bad_inputs_are_refused() {
        assert!(welch(&[1.0; 10], 1.0, &WelchSettings::new(16)).is_err());
        assert!(welch(&[1.0, f64::NAN, 1.0], 1.0, &WelchSettings::new(2)).is_err());
        assert!(welch(&[1.0; 10], 0.0, &WelchSettings::new(4)).is_err());
        let bad = WelchSettings {
            overlap: 4,
            ..WelchSettings::new(4)
        };
        match bad.validate() {
            Err(EstimatorError::OutOfRange { name, .. }) => assert_eq!(name, "overlap"),
            other => panic!("{other:?}"),
        }
        assert_eq!(fit_gd_n0(&[0.0, -1.0], &[1.0, 1.0], (0.0, 10.0)), None);
        assert_eq!(fit_gd_n0(&[0.1], &[1.0], (0.2, 1.0)), None);
    }

    #[test]
    fn fit_of_an_exact_iso_spectrum_is_exact() {
        let n: Vec<f64> = (1..200).map(|k| k as f64 * 0.01).collect();
        let gd: Vec<f64> = n.iter().map(|n| 1024e-6 * (n / 0.1).powi(-2)).collect();
        for wgt in [FitWeighting::PerBin, FitWeighting::PerLogFrequency] {
            let fit = fit_gd_n0_weighted(&n, &gd, (0.011, 2.83), wgt).unwrap();
            assert!(rel(fit, 1024e-6) < 1e-12, "{fit}");
        }
    }

    /// Spatial ISO road by sum of harmonics: h(x) = Σ √(2 Gd(n_i) Δn) cos(2π n_i x + φ_i).
    pub(crate) fn iso_profile(gd_n0: f64, dx: f64, samples: usize, seed: u64) -> Vec<f64> {
        let mut rng = Rng::new(seed);
        let dn = 0.002;
        let mut h = vec![0.0; samples];
        let mut n = 0.011;
        while n <= 2.83 {
            let amp = (2.0 * gd_n0 * (n / N0_CYCLES_PER_M).powi(-2) * dn).sqrt();
            let phase = rng.uniform_range(0.0, std::f64::consts::TAU);
            // Rotate a phasor instead of calling cos per sample (error ~1e-12 over the run).
            let (s, c) = (std::f64::consts::TAU * n * dx).sin_cos();
            let (mut re, mut im) = (phase.cos(), phase.sin());
            for v in h.iter_mut() {
                *v += amp * re;
                let r = re * c - im * s;
                im = re * s + im * c;
                re = r;
            }
            n += dn;
        }
        h
    }

    #[test]
    fn fit_recovers_gd_of_a_synthetic_d_road() {
        let gd_true = IsoClass::D.gd_geometric_mean_m3();
        let dx = 0.05;
        let h = iso_profile(gd_true, dx, 60_000, 3);
        let spec = welch(&h, 1.0 / dx, &WelchSettings::new(4096)).unwrap();
        let fit = fit_gd_n0(&spec.freq, &spec.density, (0.05, 2.0)).unwrap();
        eprintln!("fit {fit} vs {gd_true}");
        assert!(rel(fit, gd_true) < 0.2, "fit {fit} vs {gd_true}");
        assert_eq!(IsoClass::classify_gd(fit), Some(IsoClass::D));
        let fit_log = fit_gd_n0_weighted(
            &spec.freq,
            &spec.density,
            (0.05, 2.0),
            FitWeighting::PerLogFrequency,
        )
        .unwrap();
        eprintln!("log-weighted fit {fit_log}");
        assert!(rel(fit_log, gd_true) < 0.2, "log-weighted fit {fit_log}");
        // The same road seen in time at 30 km/h gives the same Gd after conversion.
        let v = 30.0 / 3.6;
        let temporal = welch(&h, v / dx, &WelchSettings::new(4096)).unwrap();
        let spatial = temporal.temporal_to_spatial(v).unwrap();
        let fit_t = fit_gd_n0(&spatial.freq, &spatial.density, (0.05, 2.0)).unwrap();
        assert!(rel(fit_t, fit) < 1e-9, "{fit_t} vs {fit}");
    }
}
