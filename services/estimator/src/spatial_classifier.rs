//! Speed-independent roughness estimate: the road estimate resampled onto a distance grid, a
//! per-metre slope-energy statistic proportional to Gd(n0), and a change detector that lets the
//! estimate average only the blocks after the latest level shift.
//!
//! # Why slope energy
//! For an ISO 8608 road with w = 2 the spatial slope dz/dx has a flat one-sided spectrum
//! (2π n0)² Gd(n0) per cycle/m. The mean square of the slope band-limited by a filter H over
//! [n_lo, n_hi] is therefore Gd(n0) · C with
//!
//! ```text
//! C = ∫_band (n0/n)² |D(n)|² |H(n)|² dn,        D(n) = 2 sin(π n Δx)/Δx  (first difference)
//! ```
//!
//! computed once from the ISO spectrum and the filters' exact digital responses (nothing is
//! fitted to data). Each block of `block_m` metres gives one estimate Gd_b = mean(s²)/C, which is
//! (approximately) Gamma-distributed with shape κ = block_m · (∫G)²/∫G², G the filtered spectrum
//! shape: a band of B cycles/m gives ≈ B independent values per metre.
//!
//! # Which band
//! The distance grid (spacing `grid_spacing_m`, Catmull–Rom interpolation of the samples) is
//! speed-independent, so are the filters. What depends on speed is which part of the ISO band the
//! samples support: the top edge must stay below `max_cycles_per_sample` × (samples per metre)
//! (= fs/v), the bottom edge's temporal frequency n_lo·v above `min_temporal_hz` (where the road
//! estimate from double-integrated accelerations is trustworthy). A small bank of bands runs in
//! parallel; each block uses the widest band its speed range supports.
//!
//! # Change detection
//! Among the blocks since the current segment's start (at most `history_m` of them), a
//! generalised likelihood-ratio test for one level shift of the Gamma mean:
//! LR(j) = 2 [K ln Ḡ − K₁ ln Ḡ₁ − K₂ ln Ḡ₂] (K = Σκ, Ḡ = κ-weighted mean, before/after j).
//! Under no change LR(j) ~ χ²₁; the threshold is the χ²₁ quantile at the per-block false-alarm
//! probability (from `false_alarms_per_km`) split Bonferroni-wise over the candidate splits.
//! When it is exceeded at the MLE split j*, the segment restarts at j*; the estimate is the
//! κ-weighted mean over the current segment's blocks, at most `max_average_m` of them, so it
//! re-converges within a few metres after a change and averages `max_average_m` on a stable
//! stretch. Samples behind the detected change point (inside the look-ahead) are decided with the
//! previous segment's estimate, so the look-ahead moves the decision boundary back onto the
//! change.
//!
//! # Welch variant
//! [`SpatialMode::Welch`]: the classic estimate instead — Hann-windowed periodograms of the grid
//! slope (pre-whitened, so the steep height spectrum cannot leak) on `welch_segment_m` segments
//! with 50 % overlap, Gd(n0) from each as the mean of P(n)/((2π n0)² r(n)) over the supported
//! band (r the first difference's response), averaged over a sliding `welch_window_m` window, no
//! change detection. Own FFT plan and buffers (allocated in `new`), since the shared `psd`
//! functions allocate per call.

use std::sync::Arc;

use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};

use crate::error::{Result, check_range};
use crate::filters::Biquad;
use crate::iso8608::{DEFAULT_BAND_CYCLES_PER_M, IsoClass, N0_CYCLES_PER_M};
use crate::pipeline::{ClassifierInput, Roughness, RoughnessClassifier};

fn unit_scale() -> f64 {
    1.0
}

/// Which roughness statistic the classifier computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SpatialMode {
    /// Per-block slope energy with level-shift detection (the default).
    #[default]
    SlopeEnergy,
    /// Welch periodograms over a sliding spatial window, Gd(n0) fit with w = 2.
    Welch,
}

/// Settings of the spatial classifier, physical units.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SpatialClassifierSettings {
    /// Statistic (default slope energy). Chosen by the classifier's name (`spatial` or
    /// `welch`), so not read from settings files.
    #[serde(skip)]
    pub mode: SpatialMode,
    /// Distance-grid spacing, m (default 0.05: grid Nyquist 10 cycles/m, far above the band).
    pub grid_spacing_m: f64,
    /// Preferred spatial band (lo, hi), cycles/m (default 0.25–2.0, inside the ISO band
    /// 0.011–2.83 with the low-pass's roll-off kept below its top). Narrower bands (halved,
    /// quartered; and (2 lo, hi) at low speed) are used when the speed does not support it.
    pub band_cycles_per_m: (f64, f64),
    /// Highest band edge per sample, cycles/sample (n_hi · v / fs ≤ this; default 0.25 where the
    /// Catmull–Rom interpolation still passes ≈ 97 % of the power).
    pub max_cycles_per_sample: f64,
    /// Lowest temporal frequency of the band edge n_lo · v, Hz (default 0.5).
    pub min_temporal_hz: f64,
    /// Block length of the slope-energy statistic, m (default 1).
    pub block_m: f64,
    /// Longest average on a stable stretch, m (default 50). The change detector, not this cap,
    /// is what follows class changes; the cap only bounds how long a gradual drift of roughness
    /// is smoothed. Longer averages pay on roads whose Gd(n0) lies near a class limit: on
    /// simulated roads with Gd(n0) log-uniform inside each class, 15 m gave 84–92 %, 50–60 m
    /// 90–97 % (at the geometric means both give 98–99.5 %).
    pub max_average_m: f64,
    /// Blocks searched for a level shift, m (default 60).
    pub history_m: f64,
    /// Tolerated false change detections per km of road without changes (default 1).
    pub false_alarms_per_km: f64,
    /// Distance that must be covered after the start of a segment before it is decided, m
    /// (default 2: at least two blocks).
    pub min_average_m: f64,
    /// Look-ahead of the decision, s (default 0.45; with the Kalman smoother's 0.05 s the total
    /// is the 0.5 s budget; 0 = strictly causal). Lets the decision boundary sit on a detected
    /// change instead of a detection delay after it.
    pub lookahead_s: f64,
    /// Below this speed the car is standing still and no class is given, m/s (default 1).
    pub min_speed_mps: f64,
    /// Distance after an invalid road sample whose blocks are discarded (filter settling), m
    /// (default 2).
    pub settle_m: f64,
    /// Geometric scale of the roads relative to full size (0.2 for a 1:5 rig; default 1). Taken
    /// from the vehicle file, so not read from settings files.
    #[serde(skip, default = "crate::spatial_classifier::unit_scale")]
    pub road_scale: f64,
    /// Welch mode: segment length, m (default 4).
    pub welch_segment_m: f64,
    /// Welch mode: averaging window, m (default 15).
    pub welch_window_m: f64,
}

impl Default for SpatialClassifierSettings {
    fn default() -> Self {
        SpatialClassifierSettings {
            mode: SpatialMode::SlopeEnergy,
            grid_spacing_m: 0.05,
            band_cycles_per_m: (0.25, 2.0),
            max_cycles_per_sample: 0.25,
            min_temporal_hz: 0.5,
            block_m: 1.0,
            max_average_m: 50.0,
            history_m: 60.0,
            false_alarms_per_km: 1.0,
            min_average_m: 2.0,
            lookahead_s: 0.45,
            min_speed_mps: 1.0,
            settle_m: 2.0,
            road_scale: 1.0,
            welch_segment_m: 4.0,
            welch_window_m: 15.0,
        }
    }
}

impl SpatialClassifierSettings {
    /// Checks every setting, naming the first bad one.
    pub fn validate(&self) -> Result<()> {
        check_range(
            "grid_spacing_m",
            self.grid_spacing_m,
            1e-3,
            1.0,
            "0.001 .. 1 m",
        )?;
        let (lo, hi) = self.band_cycles_per_m;
        check_range(
            "band_cycles_per_m.0",
            lo,
            1e-3,
            10.0,
            "0.001 .. 10 cycles/m",
        )?;
        check_range(
            "band_cycles_per_m.1",
            hi,
            lo * 2.0,
            0.4 / self.grid_spacing_m,
            "2 × lo .. 0.4 / grid_spacing_m cycles/m",
        )?;
        check_range(
            "max_cycles_per_sample",
            self.max_cycles_per_sample,
            0.01,
            0.5,
            "0.01 .. 0.5",
        )?;
        check_range(
            "min_temporal_hz",
            self.min_temporal_hz,
            0.0,
            100.0,
            "0 .. 100 Hz",
        )?;
        check_range(
            "block_m",
            self.block_m,
            self.grid_spacing_m * 4.0,
            100.0,
            "4 grid steps .. 100 m",
        )?;
        check_range(
            "max_average_m",
            self.max_average_m,
            self.block_m,
            1e4,
            "block_m .. 10 km",
        )?;
        check_range(
            "history_m",
            self.history_m,
            self.block_m * 2.0,
            1e4,
            "2 blocks .. 10 km",
        )?;
        check_range(
            "false_alarms_per_km",
            self.false_alarms_per_km,
            1e-9,
            1e3,
            "1e-9 .. 1000 per km",
        )?;
        check_range(
            "min_average_m",
            self.min_average_m,
            0.0,
            self.max_average_m,
            "0 .. max_average_m",
        )?;
        check_range("lookahead_s", self.lookahead_s, 0.0, 2.0, "0 .. 2 s")?;
        check_range(
            "min_speed_mps",
            self.min_speed_mps,
            0.0,
            100.0,
            "0 .. 100 m/s",
        )?;
        check_range("settle_m", self.settle_m, 0.0, 1e3, "0 .. 1000 m")?;
        check_range("road_scale", self.road_scale, 1e-3, 1e3, "0.001 .. 1000")?;
        check_range(
            "welch_segment_m",
            self.welch_segment_m,
            16.0 * self.grid_spacing_m,
            1e3,
            "16 grid steps .. 1000 m",
        )?;
        check_range(
            "welch_window_m",
            self.welch_window_m,
            self.welch_segment_m,
            1e4,
            "welch_segment_m .. 10 km",
        )?;
        Ok(())
    }
}

/// A band of the bank: coefficients and what follows from them (config, not state).
#[derive(Debug, Clone, PartialEq)]
struct Band {
    lo: f64,
    hi: f64,
    sections: [Biquad; 3],
    /// E[s_f²] = Gd(n0) · gain.
    gain: f64,
    /// Gamma shape of one metre's mean square.
    kappa_per_m: f64,
}

const N_BANDS: usize = 4;
const Q_BUTTER4: [f64; 2] = [0.541_196_100_146_197, 1.306_562_964_876_376_7];

impl Band {
    fn new(lo: f64, hi: f64, dx: f64) -> Band {
        let sections = [
            Biquad::highpass(lo * dx, std::f64::consts::FRAC_1_SQRT_2),
            Biquad::lowpass(hi * dx, Q_BUTTER4[0]),
            Biquad::lowpass(hi * dx, Q_BUTTER4[1]),
        ];
        // G(n) = (n0/n)² |D(n)|² |H(n)|² over the ISO band, integrated in log n (Simpson).
        let (a, b) = DEFAULT_BAND_CYCLES_PER_M;
        let steps = 4000;
        let (la, lb) = (a.ln(), b.ln());
        let hstep = (lb - la) / steps as f64;
        let (mut s1, mut s2) = (0.0, 0.0);
        for i in 0..=steps {
            let n = (la + hstep * i as f64).exp();
            let theta = std::f64::consts::TAU * n * dx;
            let d2 = (2.0 * (std::f64::consts::PI * n * dx).sin() / dx).powi(2);
            let h2: f64 = sections.iter().map(|s| s.power(theta)).product();
            let g = (N0_CYCLES_PER_M / n).powi(2) * d2 * h2;
            let w = if i == 0 || i == steps {
                1.0
            } else if i % 2 == 1 {
                4.0
            } else {
                2.0
            };
            // dn = n d(ln n)
            s1 += w * g * n;
            s2 += w * g * g * n;
        }
        let gain = s1 * hstep / 3.0;
        let g2 = s2 * hstep / 3.0;
        Band {
            lo,
            hi,
            sections,
            gain,
            kappa_per_m: gain * gain / g2,
        }
    }

    fn supported(&self, v_min: f64, v_max: f64, fs: f64, s: &SpatialClassifierSettings) -> bool {
        self.hi * v_max <= s.max_cycles_per_sample * fs && self.lo * v_min >= s.min_temporal_hz
    }
}

/// Standard normal quantile (Acklam's rational approximation, relative error < 1.2e-9).
fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    let p = p.clamp(1e-300, 1.0 - 1e-16);
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < 0.02425 {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - 0.02425 {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

/// One finished block (or Welch segment): a Gd(n0) estimate with its Gamma shape.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Block {
    gd: f64,
    kappa: f64,
    /// Distance at the block's start, m.
    x_start: f64,
    band: usize,
}

/// A decided stretch: from `x_start` on, `gd` (0 = not decidable yet).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Segment {
    x_start: f64,
    gd: f64,
    band: usize,
}

/// Welch-mode buffers (allocated in `new`).
struct WelchState {
    fft: Arc<dyn Fft<f64>>,
    window: Vec<f64>,
    /// Σ w².
    window_power: f64,
    /// Ring of the latest grid slopes, one segment long.
    ring: Vec<f64>,
    pos: usize,
    filled: usize,
    hop: usize,
    since_hop: usize,
    buf: Vec<Complex<f64>>,
    scratch: Vec<Complex<f64>>,
}

/// The spatial roughness classifier (implements [`RoughnessClassifier`]).
pub struct SpatialClassifier {
    settings: SpatialClassifierSettings,
    fs: f64,
    dx: f64,
    bands: [Band; N_BANDS],
    grid_per_block: usize,
    lookahead: usize,
    max_avg_blocks: usize,
    min_avg_blocks: usize,
    /// χ² threshold by number of candidate splits (index = count).
    thresholds: Vec<f64>,
    // --- state ---
    x_m: f64,
    /// Last four (distance, height) samples for the interpolation, oldest first.
    hist: [(f64, f64); 4],
    n_hist: usize,
    next_grid_x: f64,
    prev_grid_z: Option<f64>,
    filt: [[[f64; 2]; 3]; N_BANDS],
    block_sum: [f64; N_BANDS],
    block_count: usize,
    block_x_start: f64,
    block_v_min: f64,
    block_v_max: f64,
    taint_until_x: f64,
    block_tainted: bool,
    blocks: Vec<Block>,
    blocks_head: usize,
    blocks_len: usize,
    seg_start: usize,
    /// Absolute index of the next block.
    n_blocks: usize,
    segments: [Segment; 4],
    welch: Option<WelchState>,
    /// Look-ahead ring of (x, v) of inputs not yet decided.
    pending: Vec<(f64, f64)>,
    pending_head: usize,
    pending_len: usize,
    t_prev: Option<f64>,
}

impl SpatialClassifier {
    /// Builds the classifier for samples at `sample_rate_hz`; allocates its buffers here only.
    pub fn new(settings: &SpatialClassifierSettings, sample_rate_hz: f64) -> Result<Self> {
        settings.validate()?;
        check_range("sample_rate_hz", sample_rate_hz, 1.0, 1e6, "1 .. 1e6 Hz")?;
        let s = settings.clone();
        let dx = s.grid_spacing_m;
        let (lo, hi) = s.band_cycles_per_m;
        let bands = [
            Band::new(lo, hi, dx),
            Band::new(lo / 2.0, hi / 2.0, dx),
            Band::new(lo / 4.0, hi / 4.0, dx),
            Band::new(lo * 2.0, hi, dx),
        ];
        let grid_per_block = ((s.block_m / dx).round() as usize).max(1);
        let hist_blocks = match s.mode {
            SpatialMode::SlopeEnergy => (s.history_m / s.block_m).ceil() as usize,
            SpatialMode::Welch => (2.0 * s.welch_window_m / s.welch_segment_m).ceil() as usize + 1,
        }
        .max(2);
        let alpha_block = (s.false_alarms_per_km * s.block_m / 1000.0).min(0.5);
        let thresholds = (0..=hist_blocks)
            .map(|n| {
                let a = alpha_block / n.max(1) as f64;
                normal_quantile(a / 2.0).powi(2)
            })
            .collect();
        let welch = match s.mode {
            SpatialMode::SlopeEnergy => None,
            SpatialMode::Welch => {
                let n = ((s.welch_segment_m / dx).round() as usize).max(16);
                let fft = FftPlanner::new().plan_fft_forward(n);
                let window: Vec<f64> = (0..n)
                    .map(|i| 0.5 - 0.5 * (std::f64::consts::TAU * i as f64 / n as f64).cos())
                    .collect();
                let window_power = window.iter().map(|w| w * w).sum();
                let scratch = vec![Complex::new(0.0, 0.0); fft.get_inplace_scratch_len()];
                Some(WelchState {
                    fft,
                    window,
                    window_power,
                    ring: vec![0.0; n],
                    pos: 0,
                    filled: 0,
                    hop: (n / 2).max(1),
                    since_hop: 0,
                    buf: vec![Complex::new(0.0, 0.0); n],
                    scratch,
                })
            }
        };
        let (avg_m, min_m) = match s.mode {
            SpatialMode::SlopeEnergy => (s.max_average_m, s.min_average_m),
            SpatialMode::Welch => (s.welch_window_m, s.welch_segment_m),
        };
        let unit_m = match s.mode {
            SpatialMode::SlopeEnergy => s.block_m,
            SpatialMode::Welch => s.welch_segment_m / 2.0,
        };
        let lookahead = (s.lookahead_s * sample_rate_hz).round() as usize;
        Ok(SpatialClassifier {
            fs: sample_rate_hz,
            dx,
            bands,
            grid_per_block,
            lookahead,
            max_avg_blocks: ((avg_m / unit_m).round() as usize).max(1),
            min_avg_blocks: ((min_m / unit_m).ceil() as usize).max(1),
            thresholds,
            x_m: 0.0,
            hist: [(0.0, 0.0); 4],
            n_hist: 0,
            next_grid_x: 0.0,
            prev_grid_z: None,
            filt: [[[0.0; 2]; 3]; N_BANDS],
            block_sum: [0.0; N_BANDS],
            block_count: 0,
            block_x_start: 0.0,
            block_v_min: f64::INFINITY,
            block_v_max: 0.0,
            taint_until_x: 0.0,
            block_tainted: false,
            blocks: vec![Block::default(); hist_blocks],
            blocks_head: 0,
            blocks_len: 0,
            seg_start: 0,
            n_blocks: 0,
            segments: [Segment::default(); 4],
            welch,
            pending: vec![(0.0, 0.0); lookahead + 1],
            pending_head: 0,
            pending_len: 0,
            t_prev: None,
            settings: s,
        })
    }

    /// Gain C of band `i` (E\[s_f²\] = Gd(n0)·C) and its Gamma shape per metre, for tests/plots.
    pub fn band_constants(&self, i: usize) -> Option<(f64, f64, f64, f64)> {
        self.bands
            .get(i)
            .map(|b| (b.lo, b.hi, b.gain, b.kappa_per_m))
    }

    /// Latest Gd(n0) estimate of the current segment, m³ (0 if none yet), at full road scale.
    pub fn current_gd_n0_m3(&self) -> f64 {
        self.segments[0].gd / self.settings.road_scale
    }

    /// Block `i` of the ring, 0 = oldest kept.
    fn block(&self, i: usize) -> &Block {
        let cap = self.blocks.len();
        &self.blocks[(self.blocks_head + cap - self.blocks_len + i) % cap]
    }

    fn push_block(&mut self, b: Block) {
        let cap = self.blocks.len();
        self.blocks[self.blocks_head] = b;
        self.blocks_head = (self.blocks_head + 1) % cap;
        if self.blocks_len < cap {
            self.blocks_len += 1;
        }
        self.n_blocks += 1;
        let oldest_abs = self.n_blocks - self.blocks_len;
        if self.seg_start < oldest_abs {
            self.seg_start = oldest_abs;
        }
        if self.settings.mode == SpatialMode::SlopeEnergy {
            self.detect_change();
        }
        self.update_current();
    }

    /// κ-weighted mean of blocks with absolute indices [from, to).
    fn pooled(&self, from: usize, to: usize) -> (f64, f64, usize) {
        let oldest_abs = self.n_blocks - self.blocks_len;
        let (mut k, mut ky) = (0.0, 0.0);
        let mut band = 0;
        for abs in from.max(oldest_abs)..to {
            let b = self.block(abs - oldest_abs);
            k += b.kappa;
            ky += b.kappa * b.gd;
            band = b.band;
        }
        (if k > 0.0 { ky / k } else { 0.0 }, k, band)
    }

    fn detect_change(&mut self) {
        let oldest_abs = self.n_blocks - self.blocks_len;
        let start = self.seg_start.max(oldest_abs);
        let n = self.n_blocks - start;
        if n < 2 {
            return;
        }
        let (g_all, k_all, _) = self.pooled(start, self.n_blocks);
        if g_all.is_nan() || g_all <= 0.0 {
            return;
        }
        let ll = |k: f64, g: f64| if k > 0.0 && g > 0.0 { k * g.ln() } else { 0.0 };
        let full = ll(k_all, g_all);
        // Prefix sums over the segment's blocks, split j = first block of the new level.
        let (mut k1, mut ky1) = (0.0, 0.0);
        let (mut best, mut best_j) = (0.0, 0);
        for j in 1..n {
            let b = *self.block(start + j - 1 - oldest_abs);
            k1 += b.kappa;
            ky1 += b.kappa * b.gd;
            let k2 = k_all - k1;
            if k2 <= 0.0 || k1 <= 0.0 {
                continue;
            }
            let g1 = ky1 / k1;
            let g2 = (k_all * g_all - ky1) / k2;
            let lr = 2.0 * (full - ll(k1, g1) - ll(k2, g2));
            if lr > best {
                best = lr;
                best_j = j;
            }
        }
        let h = self.thresholds[(n - 1).min(self.thresholds.len() - 1)];
        if best > h && best_j > 0 {
            let split = start + best_j;
            let from = split.saturating_sub(self.max_avg_blocks).max(start);
            let (g_prev, _, band) = self.pooled(from, split);
            let x_split = self.block(split - oldest_abs).x_start;
            // The old segment, from its start up to the split, keeps its final estimate.
            self.segments.copy_within(0..3, 1);
            self.segments[1].gd = g_prev;
            self.segments[1].band = band;
            self.segments[0] = Segment {
                x_start: x_split,
                gd: 0.0,
                band: 0,
            };
            self.seg_start = split;
        }
    }

    fn update_current(&mut self) {
        let start = self.seg_start;
        let n = self.n_blocks - start;
        let from = self.n_blocks.saturating_sub(self.max_avg_blocks).max(start);
        let (g, _, band) = self.pooled(from, self.n_blocks);
        // Only the drive's first segment waits for `min_average_m`; a detected change already
        // carries the evidence of its blocks.
        let first_segment = self.segments[1].gd <= 0.0;
        let decided = n >= 1 && (!first_segment || n >= self.min_avg_blocks);
        self.segments[0].gd = if decided { g } else { 0.0 };
        self.segments[0].band = band;
    }

    /// Closes the running block if it is full.
    fn finish_block(&mut self) {
        let v_min = self.block_v_min;
        let v_max = self.block_v_max;
        let count = self.block_count;
        let tainted = self.block_tainted;
        let x_start = self.block_x_start;
        let sums = self.block_sum;
        self.block_sum = [0.0; N_BANDS];
        self.block_count = 0;
        self.block_tainted = false;
        self.block_x_start = self.next_grid_x;
        self.block_v_min = f64::INFINITY;
        self.block_v_max = 0.0;
        if tainted || count == 0 || v_max.is_nan() || v_max <= 0.0 {
            return;
        }
        let Some(i) =
            (0..N_BANDS).find(|&i| self.bands[i].supported(v_min, v_max, self.fs, &self.settings))
        else {
            return;
        };
        let band = &self.bands[i];
        let gd = sums[i] / count as f64 / band.gain;
        let len_m = count as f64 * self.dx;
        if gd.is_finite() && gd > 0.0 {
            self.push_block(Block {
                gd,
                kappa: band.kappa_per_m * len_m,
                x_start,
                band: i,
            });
        }
    }

    /// One grid point of height `z` at distance `x`.
    fn grid_point(&mut self, z: f64, v: f64, tainted: bool) {
        let Some(zp) = self.prev_grid_z.replace(z) else {
            return;
        };
        let slope = (z - zp) / self.dx;
        if self.block_count == 0 {
            self.block_x_start = self.next_grid_x;
        }
        self.block_tainted |= tainted;
        self.block_v_min = self.block_v_min.min(v);
        self.block_v_max = self.block_v_max.max(v);
        match self.settings.mode {
            SpatialMode::SlopeEnergy => {
                for (bi, band) in self.bands.iter().enumerate() {
                    let mut y = slope;
                    for (si, sec) in band.sections.iter().enumerate() {
                        y = sec.process(&mut self.filt[bi][si], y);
                    }
                    self.block_sum[bi] += y * y;
                }
                self.block_count += 1;
                if self.block_count >= self.grid_per_block {
                    self.finish_block();
                }
            }
            SpatialMode::Welch => self.welch_point(slope),
        }
    }

    fn welch_point(&mut self, slope: f64) {
        let Some(w) = self.welch.as_mut() else {
            return;
        };
        let n = w.ring.len();
        w.ring[w.pos] = slope;
        w.pos = (w.pos + 1) % n;
        w.filled = (w.filled + 1).min(n);
        w.since_hop += 1;
        self.block_count += 1;
        if w.filled < n || w.since_hop < w.hop {
            return;
        }
        w.since_hop = 0;
        // Segment (oldest first), mean removed, Hann window.
        let mean = w.ring.iter().sum::<f64>() / n as f64;
        for i in 0..n {
            let v = w.ring[(w.pos + i) % n] - mean;
            w.buf[i] = Complex::new(v * w.window[i], 0.0);
        }
        w.fft.process_with_scratch(&mut w.buf, &mut w.scratch);
        let v_min = self.block_v_min;
        let v_max = self.block_v_max;
        let tainted = self.block_tainted;
        let x_start = self.next_grid_x - n as f64 * self.dx;
        self.block_v_min = f64::INFINITY;
        self.block_v_max = 0.0;
        self.block_tainted = false;
        self.block_count = 0;
        let Some(bi) =
            (0..N_BANDS).find(|&i| self.bands[i].supported(v_min, v_max, self.fs, &self.settings))
        else {
            return;
        };
        if tainted {
            return;
        }
        let (lo, hi) = (self.bands[bi].lo, self.bands[bi].hi);
        let df = 1.0 / (n as f64 * self.dx);
        let fs_x = 1.0 / self.dx;
        let mut sum = 0.0;
        let mut bins = 0usize;
        let k_lo = (lo / df).ceil().max(1.0) as usize;
        let k_hi = ((hi / df).floor() as usize).min(n / 2 - 1);
        for k in k_lo..=k_hi {
            let nk = k as f64 * df;
            // One-sided PSD of the difference slope, whitened by its ideal ISO level.
            let p = 2.0 * w.buf[k].norm_sqr() / (fs_x * w.window_power);
            let arg = std::f64::consts::PI * nk * self.dx;
            let r = (arg.sin() / arg).powi(2);
            sum += p / ((std::f64::consts::TAU * N0_CYCLES_PER_M).powi(2) * r);
            bins += 1;
        }
        if bins == 0 {
            return;
        }
        let gd = sum / bins as f64;
        if gd.is_finite() && gd > 0.0 {
            self.push_block(Block {
                gd,
                // Hann bins are correlated pairwise: about half as many independent values.
                kappa: (bins as f64 / 2.0).max(1.0),
                x_start,
                band: bi,
            });
        }
    }

    /// Feeds a road sample at distance `x` (m) into the interpolation onto the grid.
    fn feed(&mut self, x: f64, z: f64, v: f64, tainted: bool) {
        self.hist.copy_within(1..4, 0);
        self.hist[3] = (x, z);
        self.n_hist = (self.n_hist + 1).min(4);
        if self.n_hist < 4 {
            if self.n_hist == 1 {
                self.next_grid_x = x;
            }
            return;
        }
        // Catmull–Rom between hist[1] and hist[2] (one sample of delay).
        let (x1, z1) = self.hist[1];
        let (x2, z2) = self.hist[2];
        let z0 = self.hist[0].1;
        let z3 = self.hist[3].1;
        let span = x2 - x1;
        if span.is_nan() || span <= 1e-9 {
            return;
        }
        // Bound the work per sample on absurd speed jumps (stays allocation-free and finite).
        let mut guard = 0;
        while self.next_grid_x <= x2 && guard < 100_000 {
            guard += 1;
            let mu = ((self.next_grid_x - x1) / span).clamp(0.0, 1.0);
            let mu2 = mu * mu;
            let mu3 = mu2 * mu;
            let zi = 0.5
                * ((2.0 * z1)
                    + (-z0 + z2) * mu
                    + (2.0 * z0 - 5.0 * z1 + 4.0 * z2 - z3) * mu2
                    + (-z0 + 3.0 * z1 - 3.0 * z2 + z3) * mu3);
            self.grid_point(zi, v, tainted);
            self.next_grid_x += self.dx;
        }
        if guard >= 100_000 {
            self.next_grid_x = x2 + self.dx;
        }
    }

    /// The decision for a sample at distance `x` with speed `v`.
    fn decide(&self, x: f64, v: f64) -> Roughness {
        if v.is_nan() || v.abs() < self.settings.min_speed_mps {
            return Roughness::default();
        }
        // The newest decided segment that starts at or before x: segments are newest first.
        let Some(seg) = self.segments.iter().find(|s| s.gd > 0.0 && x >= s.x_start) else {
            return Roughness::default();
        };
        let gd = seg.gd / self.settings.road_scale;
        if !(gd > 0.0 && gd.is_finite()) {
            return Roughness::default();
        }
        let band = &self.bands[seg.band.min(N_BANDS - 1)];
        let (lo, hi) = (
            band.lo * self.settings.road_scale,
            band.hi * self.settings.road_scale,
        );
        let n_c = (lo * hi).sqrt();
        let n0 = N0_CYCLES_PER_M;
        let freq_hz = n_c * v.abs();
        Roughness {
            freq_hz,
            // RMS road height over the band: ∫ Gd(n0) (n0/n)² dn.
            amplitude_m: (gd * n0 * n0 * (1.0 / lo - 1.0 / hi)).max(0.0).sqrt()
                * self.settings.road_scale,
            // Temporal displacement PSD at freq_hz: Gd(n)/v.
            psd_m2_per_hz: gd * (n0 / n_c).powi(2) / v.abs(),
            gd_n0_m3: gd,
            class: IsoClass::classify_gd(gd),
        }
    }

    /// Queues (x, v) of the newest input; returns the input `lookahead` samples back once the
    /// queue holds that many (immediately with no look-ahead).
    fn pending_push(&mut self, x: f64, v: f64) -> Option<(f64, f64)> {
        let cap = self.pending.len();
        let tail = (self.pending_head + self.pending_len) % cap;
        self.pending[tail] = (x, v);
        self.pending_len += 1;
        if self.pending_len < cap {
            return None;
        }
        let out = self.pending[self.pending_head];
        self.pending_head = (self.pending_head + 1) % cap;
        self.pending_len -= 1;
        Some(out)
    }
}

impl RoughnessClassifier for SpatialClassifier {
    fn step(&mut self, input: &ClassifierInput) -> Option<Roughness> {
        let v = if input.v_mps.is_finite() {
            input.v_mps.abs()
        } else {
            0.0
        };
        let dt = match self.t_prev {
            Some(tp) if input.t_s.is_finite() && input.t_s > tp && input.t_s - tp < 1.0 => {
                input.t_s - tp
            }
            _ => 1.0 / self.fs,
        };
        if input.t_s.is_finite() {
            self.t_prev = Some(input.t_s);
        }
        let z = input.road.z_r_hat_m;
        let valid = input.road.valid && z.is_finite();
        if self.n_hist > 0 {
            self.x_m += v * dt;
        }
        if !valid {
            self.taint_until_x = self.x_m + self.settings.settle_m;
        }
        let tainted = !valid || self.x_m < self.taint_until_x;
        if v >= self.settings.min_speed_mps || self.n_hist == 0 {
            self.feed(self.x_m, if z.is_finite() { z } else { 0.0 }, v, tainted);
        }
        let x = self.x_m;
        let out = self.pending_push(x, v)?;
        Some(self.decide(out.0, out.1))
    }

    fn lag_samples(&self) -> usize {
        self.lookahead
    }

    fn finish(&mut self, out: &mut dyn FnMut(Roughness)) {
        let cap = self.pending.len();
        for i in 0..self.pending_len {
            let (x, v) = self.pending[(self.pending_head + i) % cap];
            out(self.decide(x, v));
        }
        self.pending_len = 0;
        self.pending_head = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::RoadOutput;
    use crate::rng::Rng;

    /// Sum-of-harmonics ISO road (w = 2) over the ISO band, evaluated at distance x.
    struct Harmonics {
        n: Vec<f64>,
        amp: Vec<f64>,
        phase: Vec<f64>,
    }

    impl Harmonics {
        fn new(gd: f64, length_m: f64, seed: u64) -> Harmonics {
            let mut rng = Rng::new(seed);
            let dn = 1.0 / length_m;
            let (a, b) = DEFAULT_BAND_CYCLES_PER_M;
            let (mut n, mut amp, mut phase) = (vec![], vec![], vec![]);
            let mut k = (a / dn).ceil();
            while k * dn <= b {
                let ni = k * dn;
                n.push(ni);
                amp.push((2.0 * gd * (N0_CYCLES_PER_M / ni).powi(2) * dn).sqrt());
                phase.push(rng.uniform_range(0.0, std::f64::consts::TAU));
                k += 1.0;
            }
            Harmonics { n, amp, phase }
        }
        fn at(&self, x: f64) -> f64 {
            self.n
                .iter()
                .zip(&self.amp)
                .zip(&self.phase)
                .map(|((n, a), p)| a * (std::f64::consts::TAU * n * x + p).cos())
                .sum()
        }
    }

    fn run(
        cls: &mut SpatialClassifier,
        road: &dyn Fn(f64) -> f64,
        speed: &dyn Fn(f64) -> f64,
        seconds: f64,
        fs: f64,
    ) -> Vec<(f64, Roughness)> {
        let mut x = 0.0;
        let mut xs = Vec::new();
        let mut out = Vec::new();
        let n = (seconds * fs) as usize;
        for k in 0..n {
            let t = k as f64 / fs;
            let v = speed(t);
            if k > 0 {
                x += v / fs;
            }
            xs.push(x);
            let input = ClassifierInput {
                t_s: t,
                v_mps: v,
                road: RoadOutput {
                    z_r_hat_m: road(x),
                    valid: true,
                },
            };
            if let Some(r) = cls.step(&input) {
                out.push(r);
            }
        }
        cls.finish(&mut |r| out.push(r));
        xs.into_iter().zip(out).collect()
    }

    #[test]
    fn quantile_matches_reference_values() {
        assert!((normal_quantile(0.975) - 1.959_963_984_540_054).abs() < 1e-8);
        assert!((normal_quantile(1e-6) + 4.753_424_308_822_899).abs() < 1e-7);
        assert!((normal_quantile(0.3) + 0.524_400_512_708_040_7).abs() < 1e-8);
    }

    #[test]
    fn band_gain_matches_flat_slope_integral() {
        // An ideal band [lo, hi] on a flat slope spectrum would give (2π n0)² (hi − lo);
        // the Butterworth edges and the difference make it close to that, not equal.
        let cls = SpatialClassifier::new(&SpatialClassifierSettings::default(), 200.0).unwrap();
        let (lo, hi, gain, kappa) = cls.band_constants(0).unwrap();
        let ideal = (std::f64::consts::TAU * N0_CYCLES_PER_M).powi(2) * (hi - lo);
        assert!(
            (gain / ideal - 1.0).abs() < 0.15,
            "gain {gain} ideal {ideal}"
        );
        assert!(
            kappa > 0.8 * (hi - lo) && kappa < 1.5 * (hi - lo),
            "kappa {kappa}"
        );
    }

    #[test]
    fn slope_energy_recovers_gd_of_every_class_from_the_true_road() {
        for (ci, class) in IsoClass::ALL.iter().enumerate() {
            let gd = class.gd_geometric_mean_m3();
            let road = Harmonics::new(gd, 400.0, 100 + ci as u64);
            for mode in [SpatialMode::SlopeEnergy, SpatialMode::Welch] {
                let settings = SpatialClassifierSettings {
                    mode,
                    max_average_m: 300.0,
                    welch_window_m: 300.0,
                    history_m: 400.0,
                    ..SpatialClassifierSettings::default()
                };
                let mut cls = SpatialClassifier::new(&settings, 200.0).unwrap();
                run(&mut cls, &|x| road.at(x), &|_| 10.0, 32.0, 200.0);
                let est = cls.current_gd_n0_m3();
                eprintln!("{class} {mode:?} ratio {:.3}", est / gd);
                assert!(
                    (est / gd - 1.0).abs() < 0.2,
                    "{class} {mode:?}: estimate {est} vs {gd}"
                );
            }
        }
    }

    #[test]
    fn two_class_road_at_changing_speed_is_classified() {
        let a = Harmonics::new(IsoClass::B.gd_geometric_mean_m3(), 400.0, 5);
        let b = Harmonics::new(IsoClass::D.gd_geometric_mean_m3(), 400.0, 6);
        let road = |x: f64| if x < 150.0 { a.at(x) } else { b.at(x) };
        let speed = |t: f64| 6.0 + 0.4 * t;
        let mut cls = SpatialClassifier::new(&SpatialClassifierSettings::default(), 200.0).unwrap();
        let out = run(&mut cls, &road, &speed, 25.0, 200.0);
        let (mut right, mut total) = (0, 0);
        for (x, r) in &out {
            let truth = if *x < 150.0 { IsoClass::B } else { IsoClass::D };
            total += 1;
            right += usize::from(r.class == Some(truth));
        }
        let acc = right as f64 / total as f64;
        eprintln!("two-class acc {acc}");
        assert!(acc > 0.9, "accuracy {acc}");
    }

    #[test]
    fn standing_still_and_garbage_give_no_class_and_no_nan() {
        let mut cls = SpatialClassifier::new(&SpatialClassifierSettings::default(), 200.0).unwrap();
        let mut outs = Vec::new();
        for k in 0..4000 {
            let t = k as f64 / 200.0;
            let v = if k < 2000 { 10.0 } else { 0.0 };
            let z = match k % 11 {
                0 => f64::NAN,
                1 => 1e200,
                _ => (t * 7.0).sin() * 0.01,
            };
            let input = ClassifierInput {
                t_s: t,
                v_mps: if k % 13 == 0 { f64::NAN } else { v },
                road: RoadOutput {
                    z_r_hat_m: z,
                    valid: k % 17 != 0,
                },
            };
            if let Some(r) = cls.step(&input) {
                outs.push((v, r));
            }
        }
        cls.finish(&mut |r| outs.push((0.0, r)));
        assert_eq!(outs.len(), 4000);
        for (v, r) in &outs {
            assert!(r.gd_n0_m3.is_finite() && r.freq_hz.is_finite() && r.amplitude_m.is_finite());
            if *v == 0.0 {
                assert_eq!(r.class, None);
            }
        }
    }

    #[test]
    fn look_ahead_is_exactly_the_configured_number_of_samples() {
        for lookahead_s in [0.0, 0.005, 0.45] {
            let settings = SpatialClassifierSettings {
                lookahead_s,
                ..SpatialClassifierSettings::default()
            };
            let mut cls = SpatialClassifier::new(&settings, 200.0).unwrap();
            let lag = cls.lag_samples();
            assert_eq!(lag, (lookahead_s * 200.0).round() as usize);
            let mut first = None;
            let mut n_out = 0;
            for k in 0..500 {
                let input = ClassifierInput {
                    t_s: k as f64 / 200.0,
                    v_mps: 10.0,
                    road: RoadOutput {
                        z_r_hat_m: 0.0,
                        valid: true,
                    },
                };
                if cls.step(&input).is_some() {
                    first.get_or_insert(k);
                    n_out += 1;
                }
            }
            assert_eq!(first, Some(lag), "lookahead {lookahead_s}");
            cls.finish(&mut |_| n_out += 1);
            assert_eq!(n_out, 500);
        }
    }
}
