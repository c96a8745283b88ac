//! The paper's roughness estimation and ISO 8608 classification (Section II-B, eqs. 18–24,
//! Table II), as a causal, allocation-free per-sample [`RoughnessClassifier`].
//!
//! # Chain, per sample k (road estimate ẑ_r from the observer, speed v)
//! 1. **Frequency, eq. (20)** over the last T_f (`t_f_s`, n_f samples):
//!    f̂ = sqrt(Σ ż_r² / (4π² Σ z_r²)). ż_r is the backward difference
//!    d_k = (ẑ_k − ẑ_{k−1})·fs, whose gain at f is 2·fs·sin(πf/fs) instead of 2πf; we invert that
//!    gain (f̂ = fs/π · asin(r/2), r = rms(ẑ_k − ẑ_{k−1}) / rms(ẑ)), which makes eq. (20) exact
//!    for a sinusoid at any f < fs/2 (the plain form reads 1.6 % low at 20 Hz, 200 Hz). For a sum
//!    of sinusoids eq. (20) is the power-weighted RMS frequency (3, 8, 12 Hz → 8.5 Hz). When T_f
//!    holds a fractional number of cycles the plain sums ripple at 2f̂ by up to ≈ 1/(2πf̂T_f)
//!    relative (3 % at 5 Hz, T_f = 1 s), which the RMS averaging of step 3 smooths. With
//!    `remove_mean` (default) Σ z_r² is taken about the window mean, so an offset in the road
//!    estimate does not drag f̂ down. Running sums over a ring buffer, recomputed exactly from
//!    the buffer once per window so rounding cannot accumulate. Zero energy (variance below
//!    [`ENERGY_FLOOR_M2`]) → f̂ unknown.
//! 2. **Amplitude, eqs. (21)–(22)** (docs/paper.md #9): a running one-cycle DFT of ẑ_r over the last
//!    N = round(fs / f̂) samples (f̂ clamped to `[f_min_hz, f_max_hz]`),
//!    α = c·Σ_j ẑ(k−N+1+j)·cos(2πj/N), β = c·Σ_j ẑ(k−N+1+j)·sin(2πj/N), Â = sqrt(α² + β²).
//!    The printed c = 1/N gives half a sinusoid's amplitude; we use c = 2/N (the Fourier-series
//!    coefficient), keeping 1/N behind `literal_dft_scale`. The window holds exactly one cycle of
//!    the bin frequency f_b = fs/N, so a DC offset is rejected exactly. O(N) per sample
//!    (a sliding DFT cannot follow a changing N), one `sin_cos` plus a phasor rotation.
//! 3. **PSD, eq. (23)** (docs/paper.md #10): Â is RMS-averaged over `rms_window_s` (1 s, as in the text
//!    under Fig. 13), then S = Â_rms² / (2Δf) with Δf = f_b = fs/N, the one-cycle DFT's bin
//!    width: for a locally flat one-sided PSD G, E(Â²) = 2·G·f_b, so S is unbiased.
//! 4. **Thresholds, eq. (24)** with Table II (docs/paper.md #11), in one of two forms:
//!    - [`ThresholdForm::Consistent`] (default): Table II's c_r are ISO's Gd(n0) limits × n0²
//!      (D's upper 2048e-6 m³ × 0.01 ≈ 2.0e-5), i.e. Gd(n) = c_r·n^-2 with n in cycles/m. With
//!      f0 = 1 cycle/m and w = 2, eq. (24) reads S_TH = c_r·v/f², so comparing S with it is
//!      comparing the implied Gd(n0) = S·v·(n/n0)² = S·f²/(v·n0²) (n = f/v) with ISO's limits;
//!      we compute that and classify it with [`IsoClass::classify_gd`] (A–H).
//!    - [`ThresholdForm::Literal`]: eq. (24) as printed, f0 = 1/(2π) and Table II's c_r, n_r
//!      (A–F only). f/(f0·v) = 2πn is then an *angular* spatial frequency: for n_r = 2 every
//!      threshold sits a factor 4π² ≈ 39.5 (log₄ 4π² ≈ 2.65 classes) below the consistent one,
//!      so the literal form calls a road about 2.6 classes too rough (capped at F). Bands of classes with
//!      different n_r overlap or leave gaps; S is given the band nearest in log S (inside a band
//!      = distance 0; overlaps go to the band whose log-centre is nearest, then the smoother).
//!
//!    Both forms evaluate the thresholds at f_b (eq. 20's f̂ rounded to the DFT bin, where S was
//!    measured); `gd_n0_m3` is the consistent figure in both forms.
//!
//! # Scaled roads (`road_scale` = s, 0.2 for a 1:5 rig)
//! The rig car drives at its own speed v over a road whose heights and lengths are s × those of
//! a full-size road, time unscaled. We classify the full-size road: heights ÷ s and lengths ÷ s,
//! so S_full = S/s² (m²/Hz, same Hz), v_full = v/s, n_full = f/v_full, and
//! Gd_full(n0) = S_full·f_b²/(v_full·n0²) = S·f_b²/(s·v·n0²). The literal form compares S_full
//! with eq. (24) at v_full. `freq_hz`, `amplitude_m` and `psd_m2_per_hz` stay as measured.
//!
//! # Outputs and degraded input
//! `freq_hz` = eq. (20)'s f̂ (unclamped), `amplitude_m` = Â_rms (the value entering eq. 23),
//! `psd_m2_per_hz` = S (× `psd_correction`), `gd_n0_m3`, `class`. Until one T_f window (and N samples) has been seen
//! everything is 0 and the class `None`. A sample with `valid == false`, or a non-finite or
//! absurd (|ẑ| > [`MAX_ABS_ROAD_M`]) height, is not fed: the sums are carried, the last figures
//! are repeated with `gd_n0_m3 = 0` and class `None`. Below `min_speed_mps` (standing still) the
//! road is fed but no class is decided (`gd_n0_m3 = 0`). A non-finite result (cannot happen
//! for finite input, but is checked) resets the state and is counted in [`PaperClassifier::resets`].
//!
//! # Known bias
//! On an ISO road (steep n^-2 spectrum) the one-cycle DFT's rectangular window has slowly
//! decaying sidelobes (its null at 0 Hz only makes low-frequency leakage ∝ f², which G ∝ f^-2
//! cancels), so the strong low frequencies leak into Â and Gd(n0) comes out biased high:
//! integrating the window's response over an n^-2 road gives ×1.95 at f_b = 2.5–5 Hz; fed the
//! true road of ISO D at 30 km/h (sum of harmonics, 0.011–2.83 cycles/m) we measure a geometric
//! mean ×2.2 (47 % of samples exactly D, 97 % within one class, f̂ ≈ 3.4 Hz). Behind the observer,
//! which attenuates part of the band, it is ≈ ×1.7. About half a class high.

use serde::{Deserialize, Serialize};

use crate::error::{EstimatorError, Result, check_range, check_speed};
use crate::iso8608::{IsoClass, N0_CYCLES_PER_M};
use crate::pipeline::{ClassifierInput, Roughness, RoughnessClassifier};

/// Road-estimate variance below which eq. (20) has no energy to work with, m² (0.1 nm RMS).
pub const ENERGY_FLOOR_M2: f64 = 1e-20;
/// Road heights beyond this magnitude are treated as garbage (not fed), m.
pub const MAX_ABS_ROAD_M: f64 = 100.0;
/// Eq. (24)'s f0 as printed: 1/(2π) cycles/m.
pub const LITERAL_F0_CYCLES_PER_M: f64 = 1.0 / (2.0 * std::f64::consts::PI);

fn unit_scale() -> f64 {
    1.0
}

/// Which reading of eq. (24) classifies (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ThresholdForm {
    /// Table II's c_r as ISO Gd(n0) limits × n0², f0 = 1 cycle/m, w = 2: classes A–H.
    #[default]
    Consistent,
    /// Eq. (24) exactly as printed (f0 = 1/(2π), Table II's n_r): classes A–F, ≈ 2.6 classes low.
    Literal,
}

/// One row of the paper's Table II.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TableIIRow {
    /// The ISO class.
    pub class: IsoClass,
    /// Lower roughness coefficient c_r, m²/(cycles/m).
    pub c_r_lower: f64,
    /// Upper roughness coefficient c_r, m²/(cycles/m).
    pub c_r_upper: f64,
    /// Waviness exponent n_r of eq. (24), dimensionless.
    pub n_r: f64,
}

/// Table II of the paper, classes A–F.
pub const TABLE_II: [TableIIRow; 6] = [
    TableIIRow {
        class: IsoClass::A,
        c_r_lower: 1.6e-14,
        c_r_upper: 3.2e-7,
        n_r: 3.8,
    },
    TableIIRow {
        class: IsoClass::B,
        c_r_lower: 3.2e-7,
        c_r_upper: 1.2e-6,
        n_r: 3.5,
    },
    TableIIRow {
        class: IsoClass::C,
        c_r_lower: 1.2e-6,
        c_r_upper: 5.1e-6,
        n_r: 2.1,
    },
    TableIIRow {
        class: IsoClass::D,
        c_r_lower: 5.1e-6,
        c_r_upper: 2.0e-5,
        n_r: 2.0,
    },
    TableIIRow {
        class: IsoClass::E,
        c_r_lower: 2.0e-5,
        c_r_upper: 8.2e-5,
        n_r: 2.0,
    },
    TableIIRow {
        class: IsoClass::F,
        c_r_lower: 8.2e-5,
        c_r_upper: 3.3e-4,
        n_r: 1.6,
    },
];

/// Eq. (24): S_TH = c_r/v · (f/(f0·v))^-n_r, m²/Hz, for `c_r` in m²/(cycles/m), `f_hz` in Hz,
/// `f0` in cycles/m and `v_mps` in m/s (callers pass positive values).
pub fn eq24_threshold_m2_per_hz(c_r: f64, n_r: f64, f0: f64, f_hz: f64, v_mps: f64) -> f64 {
    c_r / v_mps * (f_hz / (f0 * v_mps)).powf(-n_r)
}

/// The literal (lower, upper) PSD band of a Table II row, m²/Hz: eq. (24) with f0 = 1/(2π).
pub fn literal_band_m2_per_hz(row: &TableIIRow, f_hz: f64, v_mps: f64) -> (f64, f64) {
    let th = |c_r| eq24_threshold_m2_per_hz(c_r, row.n_r, LITERAL_F0_CYCLES_PER_M, f_hz, v_mps);
    (th(row.c_r_lower), th(row.c_r_upper))
}

/// The consistent (lower, upper) PSD band of an ISO class, m²/Hz: eq. (24) with
/// c_r = Gd(n0) limit × n0², n_r = 2, f0 = 1 cycle/m, i.e. S = Gd(n0)·n0²·v/f².
pub fn consistent_band_m2_per_hz(class: IsoClass, f_hz: f64, v_mps: f64) -> (f64, f64) {
    let th =
        |gd: f64| eq24_threshold_m2_per_hz(gd * N0_CYCLES_PER_M.powi(2), 2.0, 1.0, f_hz, v_mps);
    (th(class.gd_lower_m3()), th(class.gd_upper_m3()))
}

/// Gd(n0) (m³) implied by a temporal PSD `s_m2_per_hz` measured at `f_hz` at speed `v_mps`,
/// for a w = 2 road: Gd(n0) = S·v·(n/n0)² with n = f/v, i.e. S·f²/(v·n0²). 0 when an input is
/// non-positive or non-finite.
pub fn gd_n0_from_psd(s_m2_per_hz: f64, f_hz: f64, v_mps: f64) -> f64 {
    let gd = s_m2_per_hz * f_hz * f_hz / (v_mps * N0_CYCLES_PER_M * N0_CYCLES_PER_M);
    if s_m2_per_hz > 0.0 && f_hz > 0.0 && v_mps > 0.0 && gd.is_finite() {
        gd
    } else {
        0.0
    }
}

/// The literal eq. (24) decision: the Table II band nearest to `s_m2_per_hz` in log S (see the
/// module docs); `None` for non-positive or non-finite inputs.
pub fn classify_literal(s_m2_per_hz: f64, f_hz: f64, v_mps: f64) -> Option<IsoClass> {
    let ok = |x: f64| x.is_finite() && x > 0.0;
    if !(ok(s_m2_per_hz) && ok(f_hz) && ok(v_mps)) {
        return None;
    }
    let x = s_m2_per_hz.ln();
    let mut best: Option<(f64, f64, IsoClass)> = None;
    for row in &TABLE_II {
        let (lo, hi) = literal_band_m2_per_hz(row, f_hz, v_mps);
        if !(ok(lo) && ok(hi)) {
            continue;
        }
        let (lo, hi) = (lo.ln(), hi.ln());
        let distance = if x < lo {
            lo - x
        } else if x > hi {
            x - hi
        } else {
            0.0
        };
        let to_centre = (x - 0.5 * (lo + hi)).abs();
        // Strict comparisons: on a tie the smoother (earlier) class stays.
        let better = match best {
            None => true,
            Some((d, c, _)) => distance < d || (distance == d && to_centre < c),
        };
        if better {
            best = Some((distance, to_centre, row.class));
        }
    }
    best.map(|(_, _, class)| class)
}

/// Settings of [`PaperClassifier`], in physical units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PaperClassifierSettings {
    /// Time window T_f of the frequency estimate, eq. (20), s (0.05–60; ≥ 4 samples). Paper: 1 s.
    pub t_f_s: f64,
    /// Window over which Â is RMS-averaged before eq. (23), s (0–60; 0 = no averaging). Paper: 1 s.
    pub rms_window_s: f64,
    /// Reading of eq. (24).
    pub threshold_form: ThresholdForm,
    /// Below this speed no class is decided (standing still), m/s (0–100).
    pub min_speed_mps: f64,
    /// Geometric scale of the driven road relative to a full-size road (0.001–1000; 0.2 for a
    /// 1:5 rig): heights and lengths are divided by it before classifying. Taken from the vehicle
    /// file, so not read from settings files.
    #[serde(skip, default = "crate::classify::paper_classifier::unit_scale")]
    pub road_scale: f64,
    /// Lowest frequency the one-cycle DFT window follows, Hz (> 0, < `f_max_hz`; sets the
    /// longest window fs/f_min, at most 10⁶ samples).
    pub f_min_hz: f64,
    /// Highest frequency the one-cycle DFT window follows, Hz (≤ fs/2).
    pub f_max_hz: f64,
    /// Normalise eq. (22) by the printed 1/N (Â = half a sinusoid's amplitude) instead of 2/N.
    pub literal_dft_scale: bool,
    /// Take eq. (20)'s Σ z_r² about the window mean (an offset is not roughness).
    pub remove_mean: bool,
    /// Factor applied to eq. (23)'s S (and so to Gd(n0)) before classifying (0.01–100;
    /// 1 = the paper). Not in the paper: ≈ 0.51 (= 1/1.95) removes the one-cycle DFT's leakage
    /// bias on w = 2 roads (see "Known bias").
    pub psd_correction: f64,
}

impl Default for PaperClassifierSettings {
    fn default() -> Self {
        PaperClassifierSettings {
            t_f_s: 1.0,
            rms_window_s: 1.0,
            threshold_form: ThresholdForm::Consistent,
            min_speed_mps: 1.0,
            road_scale: 1.0,
            f_min_hz: 0.2,
            f_max_hz: 50.0,
            literal_dft_scale: false,
            remove_mean: true,
            psd_correction: 1.0,
        }
    }
}

impl PaperClassifierSettings {
    /// Checks every field's range (those that do not depend on the sample rate), naming the
    /// first bad one.
    pub fn validate(&self) -> Result<()> {
        check_range("t_f_s", self.t_f_s, 0.05, 60.0, "0.05 .. 60 s")?;
        check_range("rms_window_s", self.rms_window_s, 0.0, 60.0, "0 .. 60 s")?;
        check_speed("min_speed_mps", self.min_speed_mps)?;
        check_range("road_scale", self.road_scale, 1e-3, 1e3, "0.001 .. 1000")?;
        check_range("f_min_hz", self.f_min_hz, 1e-3, 1e5, "0.001 .. 1e5 Hz")?;
        check_range("f_max_hz", self.f_max_hz, 1e-3, 1e5, "0.001 .. 1e5 Hz")?;
        check_range(
            "psd_correction",
            self.psd_correction,
            0.01,
            100.0,
            "0.01 .. 100",
        )?;
        if self.f_max_hz <= self.f_min_hz {
            return Err(EstimatorError::OutOfRange {
                name: "f_max_hz",
                value: self.f_max_hz,
                expected: "f_max_hz > f_min_hz",
            });
        }
        Ok(())
    }
}

/// Coefficients derived once from the settings and the sample rate.
#[derive(Debug, Clone, Copy)]
struct Coefficients {
    fs: f64,
    /// Samples in eq. (20)'s window.
    n_f: usize,
    /// Samples in the RMS window of Â.
    n_rms: usize,
    /// Shortest and longest one-cycle window, samples.
    n_min: usize,
    n_max: usize,
    /// Ring-buffer capacity of the road history.
    cap: usize,
    /// 2 (Fourier-series coefficient) or the printed 1, to be divided by N.
    dft_numerator: f64,
}

/// Signal state: histories and running sums (kept apart from the coefficients).
#[derive(Debug, Clone, Default)]
struct State {
    /// Road history ring; `head` is the newest sample.
    z: Vec<f64>,
    head: usize,
    /// Samples fed since the last reset (saturates at the ring capacity).
    fed: usize,
    sum_z: f64,
    sum_z2: f64,
    sum_d2: f64,
    pushes_since_exact: usize,
    /// Ring of Â² for the RMS average.
    a2: Vec<f64>,
    a2_head: usize,
    a2_len: usize,
    a2_sum: f64,
    a2_since_exact: usize,
    /// Latest one-cycle amplitude Â (before RMS averaging), m.
    last_amplitude_m: f64,
    /// Latest output, repeated for samples that are not fed.
    last: Roughness,
}

impl State {
    fn new(c: &Coefficients) -> State {
        State::emptied(vec![0.0; c.cap], vec![0.0; c.n_rms])
    }

    /// A state with no history, on the rings `z` and `a2` (zeroed, their sizes kept).
    fn emptied(mut z: Vec<f64>, mut a2: Vec<f64>) -> State {
        z.fill(0.0);
        a2.fill(0.0);
        State {
            head: z.len() - 1,
            a2_head: a2.len() - 1,
            z,
            a2,
            ..State::default()
        }
    }

    fn clear(&mut self) {
        // The rings are moved, not reallocated: a reset stays allocation-free.
        *self = State::emptied(std::mem::take(&mut self.z), std::mem::take(&mut self.a2));
    }

    /// The sample `back` samples before the newest (0 = newest); `back < cap`.
    fn z_back(&self, back: usize) -> f64 {
        let cap = self.z.len();
        self.z[(self.head + cap - back) % cap]
    }
}

/// What eq. (20) can say about the current window.
enum Frequency {
    /// Fewer than n_f + 1 samples seen (n_f heights and n_f differences).
    Filling,
    /// The window has no energy: f unknown.
    NoEnergy,
    /// f̂, Hz.
    Hz(f64),
}

/// The paper's roughness estimator and classifier (eqs. 20–24), lag 0.
#[derive(Debug, Clone)]
pub struct PaperClassifier {
    settings: PaperClassifierSettings,
    coeffs: Coefficients,
    state: State,
    invalid_samples: u64,
    resets: u64,
}

impl PaperClassifier {
    /// Validates `settings` against `sample_rate_hz` and allocates every buffer.
    pub fn new(settings: PaperClassifierSettings, sample_rate_hz: f64) -> Result<Self> {
        settings.validate()?;
        let fs = check_range("sample_rate_hz", sample_rate_hz, 1.0, 1e6, "1 .. 1e6 Hz")?;
        let n_f = (settings.t_f_s * fs).round() as usize;
        if n_f < 4 {
            return Err(EstimatorError::OutOfRange {
                name: "t_f_s",
                value: settings.t_f_s,
                expected: "at least 4 samples at the sample rate",
            });
        }
        if settings.f_max_hz > fs / 2.0 {
            return Err(EstimatorError::OutOfRange {
                name: "f_max_hz",
                value: settings.f_max_hz,
                expected: "f_max_hz <= sample_rate_hz / 2",
            });
        }
        if fs / settings.f_min_hz > 1e6 {
            return Err(EstimatorError::OutOfRange {
                name: "f_min_hz",
                value: settings.f_min_hz,
                expected: "f_min_hz >= sample_rate_hz / 1e6",
            });
        }
        let n_min = ((fs / settings.f_max_hz).round() as usize).max(2);
        let n_max = ((fs / settings.f_min_hz).round() as usize).max(n_min);
        let n_rms = ((settings.rms_window_s * fs).round() as usize).max(1);
        let coeffs = Coefficients {
            fs,
            n_f,
            n_rms,
            n_min,
            n_max,
            cap: (n_f + 1).max(n_max),
            dft_numerator: if settings.literal_dft_scale { 1.0 } else { 2.0 },
        };
        Ok(PaperClassifier {
            settings,
            state: State::new(&coeffs),
            coeffs,
            invalid_samples: 0,
            resets: 0,
        })
    }

    /// The settings in force.
    pub fn settings(&self) -> &PaperClassifierSettings {
        &self.settings
    }

    /// Samples not fed because the road estimate was invalid, non-finite or absurd.
    pub fn invalid_samples(&self) -> u64 {
        self.invalid_samples
    }

    /// Times a non-finite intermediate forced a state reset.
    pub fn resets(&self) -> u64 {
        self.resets
    }

    /// The latest one-cycle amplitude Â of eqs. (21)–(22) before RMS averaging, m.
    pub fn last_one_cycle_amplitude_m(&self) -> f64 {
        self.state.last_amplitude_m
    }

    /// Forgets the signal history (counters are kept).
    pub fn reset(&mut self) {
        self.state.clear();
    }

    /// Appends a road sample and updates eq. (20)'s running sums.
    fn push_road(&mut self, z: f64) {
        let c = self.coeffs;
        let s = &mut self.state;
        let prev = s.z[s.head];
        let had_prev = s.fed >= 1;
        // Leaving the window (n_f samples and their n_f backward differences): the sample
        // n_f back from the new one, and the difference ending at it.
        if s.fed >= c.n_f {
            let leaving = s.z_back(c.n_f - 1);
            s.sum_z -= leaving;
            s.sum_z2 -= leaving * leaving;
            if s.fed > c.n_f {
                let d = leaving - s.z_back(c.n_f);
                s.sum_d2 -= d * d;
            }
        }
        s.head = (s.head + 1) % c.cap;
        s.z[s.head] = z;
        s.fed = (s.fed + 1).min(c.cap);
        s.sum_z += z;
        s.sum_z2 += z * z;
        if had_prev {
            s.sum_d2 += (z - prev) * (z - prev);
        }
        s.pushes_since_exact += 1;
        if s.pushes_since_exact >= c.n_f {
            // Exact recomputation once per window bounds the running sums' rounding drift.
            let n = s.fed.min(c.n_f);
            let n_d = (s.fed - 1).min(c.n_f);
            let (mut sz, mut sz2, mut sd2) = (0.0, 0.0, 0.0);
            for back in 0..n {
                let v = s.z_back(back);
                sz += v;
                sz2 += v * v;
            }
            for back in 0..n_d {
                let d = s.z_back(back) - s.z_back(back + 1);
                sd2 += d * d;
            }
            s.sum_z = sz;
            s.sum_z2 = sz2;
            s.sum_d2 = sd2;
            s.pushes_since_exact = 0;
        }
    }

    /// Eq. (20) on the current window, with the backward difference's gain inverted.
    fn frequency(&self) -> Frequency {
        let c = &self.coeffs;
        let s = &self.state;
        if s.fed <= c.n_f {
            return Frequency::Filling;
        }
        let n = c.n_f as f64;
        let mean = if self.settings.remove_mean {
            s.sum_z / n
        } else {
            0.0
        };
        let var = s.sum_z2 / n - mean * mean;
        let mean_d2 = (s.sum_d2 / n).max(0.0);
        if !(var.is_finite() && var > ENERGY_FLOOR_M2 && mean_d2.is_finite()) {
            return Frequency::NoEnergy;
        }
        // r = rms(Δz)/rms(z) = 2 sin(π f / fs) for a sinusoid; eq. (20) ≈ r·fs/(2π) for f ≪ fs.
        let half_r = (0.5 * (mean_d2 / var).sqrt()).min(1.0);
        Frequency::Hz(c.fs / std::f64::consts::PI * half_r.asin())
    }

    /// Eqs. (21)–(22): one-cycle DFT amplitude over the newest `n` samples (`2 <= n <= fed`).
    fn one_cycle_amplitude(&self, n: usize) -> f64 {
        let s = &self.state;
        let (sin_d, cos_d) = (std::f64::consts::TAU / n as f64).sin_cos();
        let (mut cos_j, mut sin_j) = (1.0, 0.0);
        let (mut alpha, mut beta) = (0.0, 0.0);
        for j in 0..n {
            let v = s.z_back(n - 1 - j);
            alpha += v * cos_j;
            beta += v * sin_j;
            let next_cos = cos_j * cos_d - sin_j * sin_d;
            sin_j = sin_j * cos_d + cos_j * sin_d;
            cos_j = next_cos;
        }
        let scale = self.coeffs.dft_numerator / n as f64;
        (scale * alpha).hypot(scale * beta)
    }

    /// Adds Â² to the RMS window; returns Â_rms.
    fn push_amplitude(&mut self, amplitude_m: f64) -> f64 {
        let n_rms = self.coeffs.n_rms;
        let s = &mut self.state;
        let a2 = amplitude_m * amplitude_m;
        s.a2_head = (s.a2_head + 1) % n_rms;
        if s.a2_len == n_rms {
            s.a2_sum -= s.a2[s.a2_head];
        } else {
            s.a2_len += 1;
        }
        s.a2[s.a2_head] = a2;
        s.a2_sum += a2;
        s.a2_since_exact += 1;
        if s.a2_since_exact >= n_rms {
            s.a2_sum = s.a2.iter().take(s.a2_len).sum();
            s.a2_since_exact = 0;
        }
        (s.a2_sum.max(0.0) / s.a2_len as f64).sqrt()
    }

    fn process(&mut self, input: &ClassifierInput) -> Roughness {
        let z = input.road.z_r_hat_m;
        if !(input.road.valid && z.is_finite() && z.abs() <= MAX_ABS_ROAD_M) {
            self.invalid_samples += 1;
            return Roughness {
                gd_n0_m3: 0.0,
                class: None,
                ..self.state.last
            };
        }
        self.push_road(z);
        let f_hat = match self.frequency() {
            Frequency::Filling => return Roughness::default(),
            Frequency::NoEnergy => {
                // A window without energy has no amplitude either.
                self.state.last_amplitude_m = 0.0;
                let a_rms = self.push_amplitude(0.0);
                return Roughness {
                    amplitude_m: a_rms,
                    ..Roughness::default()
                };
            }
            Frequency::Hz(f) => f,
        };
        let c = self.coeffs;
        let f_window = f_hat.clamp(self.settings.f_min_hz, self.settings.f_max_hz);
        let n = ((c.fs / f_window).round() as usize).clamp(c.n_min, c.n_max);
        if self.state.fed < n {
            return Roughness {
                freq_hz: f_hat,
                ..Roughness::default()
            };
        }
        let amplitude = self.one_cycle_amplitude(n);
        self.state.last_amplitude_m = amplitude;
        let a_rms = self.push_amplitude(amplitude);
        let f_bin = c.fs / n as f64;
        // eq. (23) with Δf = f_b.
        let psd = self.settings.psd_correction * a_rms * a_rms / (2.0 * f_bin);
        let scale = self.settings.road_scale;
        let moving = input.v_mps.is_finite() && input.v_mps >= self.settings.min_speed_mps;
        let (gd_n0_m3, class) = if moving && input.v_mps > 0.0 {
            let v_full = input.v_mps / scale;
            let s_full = psd / (scale * scale);
            let gd = gd_n0_from_psd(s_full, f_bin, v_full);
            let class = match self.settings.threshold_form {
                ThresholdForm::Consistent => IsoClass::classify_gd(gd),
                ThresholdForm::Literal => classify_literal(s_full, f_bin, v_full),
            };
            (gd, class)
        } else {
            (0.0, None)
        };
        Roughness {
            freq_hz: f_hat,
            amplitude_m: a_rms,
            psd_m2_per_hz: psd,
            gd_n0_m3,
            class,
            // Eqs. (20)–(24) assume ISO's simplified spectrum and fit no waviness: unknown.
            waviness: 0.0,
            event: None,
        }
    }
}

impl RoughnessClassifier for PaperClassifier {
    fn step(&mut self, input: &ClassifierInput) -> Option<Roughness> {
        let r = self.process(input);
        let finite = [r.freq_hz, r.amplitude_m, r.psd_m2_per_hz, r.gd_n0_m3]
            .iter()
            .all(|x| x.is_finite());
        if finite {
            self.state.last = r;
            Some(r)
        } else {
            self.resets += 1;
            self.state.clear();
            Some(Roughness::default())
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::iso8608::class_coordinate;
    use crate::pipeline::RoadOutput;
    use crate::sim::rng::Rng;
    use std::f64::consts::{PI, TAU};

    const FS: f64 = 200.0;

    fn input(t_s: f64, v_mps: f64, z: f64) -> ClassifierInput {
        ClassifierInput {
            t_s,
            v_mps,
            road: RoadOutput {
                z_r_hat_m: z,
                valid: true,
            },
        }
    }

    /// Runs `signal` at constant speed; returns every output.
    fn run(
        settings: PaperClassifierSettings,
        v: f64,
        signal: impl Fn(f64) -> f64,
        seconds: f64,
    ) -> Vec<Roughness> {
        let mut c = PaperClassifier::new(settings, FS).unwrap();
        let n = (seconds * FS) as usize;
        (0..n)
            .map(|k| {
                let t = k as f64 / FS;
                c.step(&input(t, v, signal(t))).unwrap()
            })
            .collect()
    }

    #[test]
    fn eq20_gives_a_sinusoids_frequency() {
        // A whole number of cycles in T_f = 1 s: exact at every sample (the asin form).
        for f in [2.0, 7.0, 12.0, 30.0] {
            let out = run(
                PaperClassifierSettings::default(),
                8.0,
                |t| 0.1 * (TAU * f * t + 0.3).sin() + 0.02,
                3.0,
            );
            for r in &out[FS as usize..] {
                assert!((r.freq_hz - f).abs() < 1e-3 * f, "{f}: {}", r.freq_hz);
            }
        }
        // A fractional number of cycles: Σz² and Σż² ripple in antiphase at 2f, by up to
        // ≈ 1/(2πfT_f) relative (first order; 1.25× allows the second order and the removed
        // window mean); the mean over time is within 1 %.
        for f in [2.6, 3.3, 5.7, 9.45] {
            let out = run(
                PaperClassifierSettings::default(),
                8.0,
                |t| 0.1 * (TAU * f * t + 0.3).sin() + 0.02,
                6.0,
            );
            let settled = &out[FS as usize..];
            let bound = 1.25 / (TAU * f * 1.0);
            for r in settled {
                assert!((r.freq_hz - f).abs() < bound * f, "{f}: {}", r.freq_hz);
            }
            let mean = settled.iter().map(|r| r.freq_hz).sum::<f64>() / settled.len() as f64;
            assert!((mean - f).abs() < 0.01 * f, "{f}: mean {mean}");
        }
        // Sum of 3, 8, 12 Hz at equal amplitude: the power-weighted RMS frequency.
        let expected = ((9.0 + 64.0 + 144.0) / 3.0f64).sqrt();
        let out = run(
            PaperClassifierSettings::default(),
            8.0,
            |t| {
                [3.0, 8.0, 12.0]
                    .iter()
                    .map(|f| 0.01 * (TAU * f * t).sin())
                    .sum()
            },
            3.0,
        );
        let f = out.last().unwrap().freq_hz;
        assert!((f - expected).abs() < 0.02 * expected, "{f} vs {expected}");
    }

    #[test]
    fn one_cycle_amplitude_is_the_sinusoids_amplitude() {
        let amp = 0.05;
        // fs/f an integer: one exact cycle, Â is exact at every sample.
        let mut c = PaperClassifier::new(PaperClassifierSettings::default(), FS).unwrap();
        for k in 0..600 {
            let t = k as f64 / FS;
            c.step(&input(t, 8.0, amp * (TAU * 5.0 * t + 1.0).sin()))
                .unwrap();
            if k > 250 {
                let a = c.last_one_cycle_amplitude_m();
                assert!((a - amp).abs() < 1e-9, "{a}");
            }
        }
        // Other frequencies: the RMS-averaged amplitude within 1 %; the printed 1/N halves it.
        for f in [2.6, 3.7, 7.0, 11.0, 23.0] {
            let sig = |t: f64| amp * (TAU * f * t).sin();
            let out = run(PaperClassifierSettings::default(), 8.0, sig, 4.0);
            let a = out.last().unwrap().amplitude_m;
            assert!((a - amp).abs() < 0.01 * amp, "{f} Hz: {a}");
            let literal = PaperClassifierSettings {
                literal_dft_scale: true,
                ..Default::default()
            };
            let a_lit = run(literal, 8.0, sig, 4.0).last().unwrap().amplitude_m;
            assert!(
                (a_lit - amp / 2.0).abs() < 0.01 * amp,
                "{f} Hz literal: {a_lit}"
            );
        }
    }

    #[test]
    fn psd_and_gd_of_a_sinusoid_follow_eq23() {
        // 5 Hz, 1 cm at 10 m/s: S = A²/(2 f), Gd(n0) = S f²/(v n0²).
        let (amp, f, v) = (0.01, 5.0, 10.0);
        let out = run(
            PaperClassifierSettings::default(),
            v,
            |t| amp * (TAU * f * t).sin(),
            3.0,
        );
        let r = out.last().unwrap();
        let s = amp * amp / (2.0 * f);
        assert!(
            (r.psd_m2_per_hz - s).abs() < 1e-6 * s,
            "{}",
            r.psd_m2_per_hz
        );
        let gd = s * f * f / (v * 0.01);
        assert!(
            (r.gd_n0_m3 - gd).abs() < 1e-6 * gd,
            "{} vs {gd}",
            r.gd_n0_m3
        );
        assert_eq!(r.class, IsoClass::classify_gd(gd));
    }

    /// Temporal ISO road at speed v: Σ √(2 Gd(n_i) Δn) cos(2π n_i v t + φ_i), n in 0.011–2.83.
    fn iso_road_in_time(gd_n0: f64, v: f64, samples: usize, seed: u64) -> Vec<f64> {
        let mut rng = Rng::new(seed);
        let dn = 0.002;
        let mut z = vec![0.0; samples];
        let mut n = 0.011;
        while n <= 2.83 {
            let amp = (2.0 * gd_n0 * (n / N0_CYCLES_PER_M).powi(-2) * dn).sqrt();
            let phase = rng.uniform_range(0.0, TAU);
            let (s, c) = (TAU * n * v / FS).sin_cos();
            let (mut re, mut im) = (phase.cos(), phase.sin());
            for x in z.iter_mut() {
                *x += amp * re;
                let r = re * c - im * s;
                im = re * s + im * c;
                re = r;
            }
            n += dn;
        }
        z
    }

    fn classify_series(settings: PaperClassifierSettings, v: f64, z: &[f64]) -> Vec<Roughness> {
        let mut c = PaperClassifier::new(settings, FS).unwrap();
        z.iter()
            .enumerate()
            .map(|(k, &x)| c.step(&input(k as f64 / FS, v, x)).unwrap())
            .collect()
    }

    #[test]
    fn iso_d_road_at_30_kmh_gives_the_right_order_of_gd() {
        let v = 30.0 / 3.6;
        let gd_true = IsoClass::D.gd_geometric_mean_m3();
        let z = iso_road_in_time(gd_true, v, (120.0 * FS) as usize, 21);
        let out = classify_series(PaperClassifierSettings::default(), v, &z);
        let settled = &out[(5.0 * FS) as usize..];
        // Geometric mean of the estimate's Gd(n0), and the class accuracy.
        let mean_coord = settled
            .iter()
            .map(|r| class_coordinate(r.gd_n0_m3))
            .sum::<f64>()
            / settled.len() as f64;
        let ratio = 4f64.powf(mean_coord - class_coordinate(gd_true));
        let exact = settled
            .iter()
            .filter(|r| r.class == Some(IsoClass::D))
            .count();
        let within_one = settled
            .iter()
            .filter(|r| r.class.is_some_and(|c| c.index().abs_diff(3) <= 1))
            .count();
        let mean_f = settled.iter().map(|r| r.freq_hz).sum::<f64>() / settled.len() as f64;
        eprintln!(
            "ISO D @30 km/h: Gd ratio {ratio:.2}, exact {:.1} %, within one {:.1} %, mean f {mean_f:.2} Hz",
            100.0 * exact as f64 / settled.len() as f64,
            100.0 * within_one as f64 / settled.len() as f64
        );
        // Right order of magnitude, biased high by leakage as the module docs say.
        assert!((0.8..3.0).contains(&ratio), "Gd ratio {ratio}");
        assert!(within_one as f64 > 0.9 * settled.len() as f64);
    }

    #[test]
    fn literal_thresholds_call_a_road_about_two_and_a_half_classes_rougher() {
        // A B road, so the literal result is not capped at F.
        let v = 30.0 / 3.6;
        let z = iso_road_in_time(
            IsoClass::B.gd_geometric_mean_m3(),
            v,
            (60.0 * FS) as usize,
            4,
        );
        let mean_index = |form| {
            let settings = PaperClassifierSettings {
                threshold_form: form,
                ..Default::default()
            };
            let out = classify_series(settings, v, &z);
            let settled = &out[(5.0 * FS) as usize..];
            let decided: Vec<f64> = settled
                .iter()
                .filter_map(|r| r.class.map(|c| c.index() as f64))
                .collect();
            assert_eq!(decided.len(), settled.len());
            decided.iter().sum::<f64>() / decided.len() as f64
        };
        let (cons, lit) = (
            mean_index(ThresholdForm::Consistent),
            mean_index(ThresholdForm::Literal),
        );
        eprintln!("ISO B @30 km/h mean class index: consistent {cons:.2}, literal {lit:.2}");
        assert!(
            (1.5..3.5).contains(&(lit - cons)),
            "consistent {cons}, literal {lit}"
        );
    }

    #[test]
    fn literal_and_consistent_thresholds_differ_by_four_pi_squared() {
        let four_pi2 = 4.0 * PI * PI;
        for (f, v) in [(2.0, 8.3), (7.0, 22.0), (0.5, 3.0)] {
            for row in &TABLE_II {
                // Same c_r and n_r: f0 = 1 vs f0 = 1/(2π) scales S_TH by (2π)^n_r.
                let cons = eq24_threshold_m2_per_hz(row.c_r_upper, row.n_r, 1.0, f, v);
                let (_, lit) = literal_band_m2_per_hz(row, f, v);
                let expected = (TAU).powf(row.n_r);
                assert!((cons / lit / expected - 1.0).abs() < 1e-12);
            }
            // The n_r = 2 rows against ISO's limits: 4π² up to Table II's rounding (≤ 3 %).
            for row in &TABLE_II[3..5] {
                let (lo_c, hi_c) = consistent_band_m2_per_hz(row.class, f, v);
                let (lo_l, hi_l) = literal_band_m2_per_hz(row, f, v);
                assert!(
                    (hi_c / hi_l / four_pi2 - 1.0).abs() < 0.03,
                    "{:?}",
                    row.class
                );
                assert!(
                    (lo_c / lo_l / four_pi2 - 1.0).abs() < 0.03,
                    "{:?}",
                    row.class
                );
            }
        }
        // Inside D's literal band at (f, v) → D; far above F → F; far below A → A.
        let (f, v) = (3.0, 8.0);
        let (lo, hi) = literal_band_m2_per_hz(&TABLE_II[3], f, v);
        assert_eq!(classify_literal((lo * hi).sqrt(), f, v), Some(IsoClass::D));
        assert_eq!(classify_literal(1.0, f, v), Some(IsoClass::F));
        assert_eq!(classify_literal(1e-30, f, v), Some(IsoClass::A));
        assert_eq!(classify_literal(f64::NAN, f, v), None);
        // Consistent band ⇔ classify_gd of the implied Gd(n0).
        for class in IsoClass::ALL {
            let (lo, hi) = consistent_band_m2_per_hz(class, f, v);
            let s = if hi.is_finite() {
                0.5 * (lo + hi)
            } else {
                lo * 2.0
            };
            assert_eq!(IsoClass::classify_gd(gd_n0_from_psd(s, f, v)), Some(class));
        }
    }

    #[test]
    fn scaled_rig_road_classifies_like_the_full_size_road() {
        let v = 30.0 / 3.6;
        let z = iso_road_in_time(IsoClass::C.gd_geometric_mean_m3(), v, 4000, 8);
        let full = classify_series(PaperClassifierSettings::default(), v, &z);
        // The 1:5 rig: heights × 0.2 and, over a road 0.2 × as long, speed × 0.2.
        let s = 0.2;
        let rig_z: Vec<f64> = z.iter().map(|x| x * s).collect();
        let rig_settings = PaperClassifierSettings {
            road_scale: s,
            ..Default::default()
        };
        let rig = classify_series(rig_settings, v * s, &rig_z);
        for (a, b) in full.iter().zip(&rig).skip(300) {
            assert!((a.gd_n0_m3 - b.gd_n0_m3).abs() <= 1e-9 * a.gd_n0_m3);
            assert_eq!(a.class, b.class);
            assert!((b.amplitude_m - s * a.amplitude_m).abs() <= 1e-12);
        }
        // Unscaled settings on the rig data see a smoother, slower road: different Gd.
        let naive = classify_series(PaperClassifierSettings::default(), v * s, &rig_z);
        let last = naive.last().unwrap().gd_n0_m3 / full.last().unwrap().gd_n0_m3;
        assert!((last - s).abs() < 1e-9, "{last}");
    }

    #[test]
    fn invalid_input_slow_speed_and_silence_give_no_class_and_no_nan() {
        let mut c = PaperClassifier::new(PaperClassifierSettings::default(), FS).unwrap();
        let sig = |t: f64| 0.01 * (TAU * 4.0 * t).sin();
        let mut k = 0;
        let mut step = |c: &mut PaperClassifier, v: f64, z: f64, valid: bool| {
            let t = k as f64 / FS;
            k += 1;
            let mut i = input(t, v, if z.is_nan() { sig(t) } else { z });
            i.road.valid = valid;
            c.step(&i).unwrap()
        };
        for _ in 0..100 {
            let r = step(&mut c, 10.0, f64::NAN, true);
            assert_eq!(r.class, None, "filling");
        }
        for _ in 0..300 {
            step(&mut c, 10.0, f64::NAN, true);
        }
        let good = step(&mut c, 10.0, f64::NAN, true);
        assert!(good.class.is_some());
        // Garbage in: not fed, figures carried, no class.
        for z in [f64::INFINITY, f64::NEG_INFINITY, 1e300, -1e5] {
            let r = step(&mut c, 10.0, z, true);
            assert_eq!(r.class, None);
            assert_eq!(r.freq_hz, good.freq_hz);
            assert_eq!(r.gd_n0_m3, 0.0);
        }
        let r = step(&mut c, 10.0, 0.0, false);
        assert_eq!(r.class, None);
        assert_eq!(c.invalid_samples(), 5);
        // Valid again: sums were carried, a class right away.
        assert!(step(&mut c, 10.0, f64::NAN, true).class.is_some());
        // Standing still or a non-finite speed: no class.
        for v in [0.0, 0.5, -3.0, f64::NAN, f64::INFINITY] {
            let r = step(&mut c, v, f64::NAN, true);
            assert_eq!(r.class, None, "v = {v}");
            assert_eq!(r.gd_n0_m3, 0.0);
        }
        // Silence: zero energy → f unknown, no class.
        for _ in 0..400 {
            let r = step(&mut c, 10.0, 0.0, true);
            assert!(
                [r.freq_hz, r.amplitude_m, r.psd_m2_per_hz, r.gd_n0_m3]
                    .iter()
                    .all(|x| x.is_finite())
            );
        }
        let r = step(&mut c, 10.0, 0.0, true);
        assert_eq!((r.freq_hz, r.class), (0.0, None));
        assert_eq!(c.resets(), 0);
        // Random garbage never produces NaN.
        let mut rng = Rng::new(1);
        for _ in 0..5000 {
            let z = match rng.below(4) {
                0 => rng.gaussian() * 1e-12,
                1 => rng.gaussian() * 50.0,
                2 => f64::NAN,
                _ => rng.gaussian() * 1e-3,
            };
            let r = step(&mut c, rng.uniform_range(-5.0, 60.0), z, rng.below(10) > 0);
            assert!(
                [r.freq_hz, r.amplitude_m, r.psd_m2_per_hz, r.gd_n0_m3]
                    .iter()
                    .all(|x| x.is_finite())
            );
        }
    }

    #[test]
    fn running_sums_do_not_drift() {
        // Large offset, small signal, long run: the frequency still matches a fresh classifier
        // that only saw the last window.
        let sig = |t: f64| 5.0 + 1e-4 * (TAU * 6.0 * t).sin() + 3e-5 * (TAU * 17.0 * t).cos();
        let n = 100_000;
        let mut long = PaperClassifier::new(PaperClassifierSettings::default(), FS).unwrap();
        let mut fresh = PaperClassifier::new(PaperClassifierSettings::default(), FS).unwrap();
        let (mut a, mut b) = (Roughness::default(), Roughness::default());
        for k in 0..n {
            let t = k as f64 / FS;
            a = long.step(&input(t, 10.0, sig(t))).unwrap();
            if k >= n - 1000 {
                b = fresh.step(&input(t, 10.0, sig(t))).unwrap();
            }
        }
        assert!(
            (a.freq_hz - b.freq_hz).abs() < 1e-6 * b.freq_hz,
            "{a:?} {b:?}"
        );
        assert!((a.amplitude_m - b.amplitude_m).abs() < 1e-6 * b.amplitude_m);
    }

    #[test]
    fn settings_are_validated_by_name() {
        let name_of = |s: PaperClassifierSettings, fs: f64| match PaperClassifier::new(s, fs) {
            Err(EstimatorError::OutOfRange { name, .. }) => name,
            other => panic!("{:?}", other.map(|_| ())),
        };
        let d = PaperClassifierSettings::default();
        assert!(d.validate().is_ok());
        let cases = [
            (PaperClassifierSettings { t_f_s: 0.0, ..d }, "t_f_s"),
            (
                PaperClassifierSettings {
                    rms_window_s: -1.0,
                    ..d
                },
                "rms_window_s",
            ),
            (
                PaperClassifierSettings {
                    min_speed_mps: f64::NAN,
                    ..d
                },
                "min_speed_mps",
            ),
            (
                PaperClassifierSettings {
                    road_scale: 0.0,
                    ..d
                },
                "road_scale",
            ),
            (PaperClassifierSettings { f_min_hz: 0.0, ..d }, "f_min_hz"),
            (PaperClassifierSettings { f_max_hz: 0.1, ..d }, "f_max_hz"),
            (
                PaperClassifierSettings {
                    psd_correction: 0.0,
                    ..d
                },
                "psd_correction",
            ),
        ];
        for (s, name) in cases {
            assert_eq!(name_of(s, FS), name);
        }
        assert_eq!(name_of(d, 50.0), "f_max_hz");
        assert_eq!(name_of(d, f64::NAN), "sample_rate_hz");
        let tiny = PaperClassifierSettings {
            t_f_s: 0.05,
            f_max_hz: 5.0,
            ..d
        };
        assert_eq!(name_of(tiny, 20.0), "t_f_s");
    }
}
