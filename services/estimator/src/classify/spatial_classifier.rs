//! Speed-independent roughness estimate: the road estimate resampled onto a distance grid,
//! per-metre slope energies in contiguous octaves, a joint maximum-likelihood fit of the ISO 8608
//! level Gd(n0) and waviness w, a change detector that lets the estimate average only the blocks
//! after the latest level shift, and a robust block test that reports short events (potholes,
//! bumps, joints) and keeps them out of the average.
//!
//! # Why slope energy, and why octaves
//! For an ISO 8608 road Gd(n) = Gd(n0)·(n/n0)^-w the spatial slope dz/dx has the one-sided
//! spectrum (2π n)² Gd(n). The mean square of the slope band-limited by a filter H_b is
//! Gd(n0)·C_b(w) with
//!
//! ```text
//! C_b(w) = ∫ (n/n0)^-w |D(n)|² |H_b(n)|² dn,        D(n) = 2 sin(π n Δx)/Δx  (first difference)
//! ```
//!
//! computed once, on a grid of w, from the filters' exact digital responses (nothing is fitted to
//! data). For w = 2 the slope spectrum is flat and one wide band would do; for w ≠ 2 a constant
//! computed at w = 2 extrapolates the level measured around 0.3–2 cycles/m to n0 = 0.1 with the
//! wrong slope. So the band `band_cycles_per_m` is split into contiguous octaves (the top one
//! ends at the band's top), each with its own band-pass and C_b(w) table. One block of `block_m`
//! metres gives, per octave, a mean square E_b that is (approximately) Gamma-distributed with
//! mean Gd(n0)·C_b(w) and shape κ_b = block_m·(∫G_b)²/∫G_b² (≈ the octave's width in cycles/m
//! per metre).
//!
//! # The fit (ISO 8608's straight line in log-log, done as a likelihood)
//! On the current segment's pooled sums K_b = Σκ_b, T_b = Σκ_b E_b the Gamma log-likelihood is
//! ℓ(G, w) = −Σ_b [K_b ln(G C_b(w)) + T_b/(G C_b(w))]. The level profiles out in closed form,
//! Ĝ(w) = Σ_b T_b/C_b(w) / Σ_b K_b, leaving a 1-D search over the w grid of
//! ℓ(w) = −K ln Ĝ(w) − Σ_b K_b ln C_b(w) − (w − w̄)²/(2 σ_w²), the last term a weak prior around
//! the drive's waviness w̄, ISO's 2 until the drive teaches another (see below;
//! `waviness_prior_sd`, 0 fixes w = 2). The waviness needs much more road than the level (a w
//! error δw moves ln Gd(n0) by δw·ln(n_c/n0), n_c ≈ 1 cycle/m the centre of the
//! information), so w is fitted on up to `waviness_window_m` of the segment and the level, given
//! ŵ, on up to `max_average_m`. Low octaves carry the lever arm: each octave reaches as low as the
//! speed allows (see below), and an octave's blocks are only used one settling length (one of its
//! longest wavelengths) after a segment start, an event or a gap in its support, so its filter's
//! memory of another road does not leak into the fit.
//!
//! # The drive's waviness
//! The prior's centre is learnt: a town's streets or a motorway are built one way, and w = 1.6
//! on every stretch read with a prior at 2 loses a fifth of the samples. Each closed segment
//! adds its data's own w (the vertex and curvature of its likelihood at three grid points)
//! to a hierarchical model: a stretch's w is the drive's plus a spread (`waviness_prior_sd` to
//! start with, then learnt from the segments' residuals against the prior that predicted
//! them); the drive's is 2 within `waviness_iso_sd` for most drives and within
//! `waviness_other_sd` for a share `waviness_other_share` of them. The mixture is what keeps a
//! small tilt common to all fits (a calibration error) from being learnt as the road's, while
//! another waviness is learnt within a few segments. Evidence fades over `waviness_memory_m`.
//!
//! # Which octaves
//! The distance grid (spacing `grid_spacing_m`, Catmull–Rom interpolation of the samples) is
//! speed-independent, so are the filters. What depends on speed is which octaves the samples
//! support: an octave's top must stay below `max_cycles_per_sample` × (samples per metre)
//! (= fs/v), its bottom's temporal frequency n_lo·v above `min_temporal_hz` (and above
//! `min_temporal_body_ratio` × the car's body-mode frequency, 0 by default). All octaves run
//! all the time; each block records which were supported. The interpolation onto the grid
//! passes less of an octave's power the nearer its top is to the samples' Nyquist frequency;
//! that share is computed once per octave from the Catmull–Rom kernel's Fourier transform and
//! divided out of each block's energy at the block's speed.
//!
//! With the road observer's design ([`SpatialDesign::with_observer_pass`]) two more things are
//! known per octave and speed: the share of the road's power the observer passes, and the
//! energy the sensors' noise puts into the octave. Both are divided out or taken off each
//! block; an octave the observer passes less than `min_observer_share` of, or whose noise
//! exceeds `max_noise_ratio` × the energy the current level gives it, does not count in that
//! block. That is what decides how far below the body mode a car's octaves are read: for a
//! full-size car with its accelerometers the noise stays two classes below a class-A road down
//! to 0.2 Hz, for the 1:5 rig car (the same sensors on a fifth of the road) it swamps class A
//! and B below the body mode.
//!
//! # Change detection
//! Among the blocks since the current segment's start (at most `history_m` of them), a
//! generalised likelihood-ratio test for one level shift of the Gamma mean:
//! LR(j) = 2 [K ln Ḡ − K₁ ln Ḡ₁ − K₂ ln Ḡ₂] (K = Σκ, Ḡ = κ-weighted mean, before/after j), on
//! each block's level Gd_k = Σ_b κ_b E_b/C_b(ŵ) / Σ_b κ_b at the segment's current ŵ (so a speed
//! change that moves the octaves in use does not look like a level shift on a w ≠ 2 road).
//! Under no change LR(j) ~ χ²₁; the threshold is the χ²₁ quantile at the per-block false-alarm
//! probability (from `false_alarms_per_km`) split Bonferroni-wise over the candidate splits.
//! When it is exceeded at the MLE split j*, the segment restarts at j*; the estimate is re-fitted
//! on the current segment's blocks, so it re-converges within a few metres after a change and
//! averages `max_average_m` on a stable stretch. Samples behind the detected change point (inside
//! the look-ahead) are decided with the previous segment's estimate, so the look-ahead moves the
//! decision boundary back onto the change. A shift whose ratio passes only a lower, provisional
//! threshold (`provisional_false_alarms_per_km`) decides the look-ahead's samples after its split
//! with the level fitted there, without restarting the segment: a real change is switched to a
//! few metres earlier, and a false one costs a few metres of decisions, not the segment's fit.
//!
//! # Dispersion: roads whose roughness wanders
//! The test's χ²₁ holds for Gamma energies about one level. A measured road's local roughness
//! wanders about its section's level (patches, repairs, wear): on the suite's `patchy` roads
//! (local power log-normal, sd 0.5 in ln power, correlated over 10 m) the ratio took patches
//! for changes and the level followed them: class centres read 87.9 % against 98.4 % on
//! stationary roads, with 1.2 false event reports per km. The drive's dispersion φ is the faded
//! mean of (g₂ − g₁)² / (ḡ² (1/k₁ + 1/k₂)) over pairs of 10 m chunk levels one chunk apart
//! inside decided segments (pairs the test later split are dropped), taken one standard error
//! down and never below 1. It divides the ratio (quasi-likelihood), widens the average's
//! extension test by √φ, and a held run of outlying blocks is reported as an event only if its
//! peak is φ times the event factor over the segment's level (it is kept out of the level
//! either way). On stationary roads φ stays at 1 (the statistic reads 0.75–1.07); on those
//! patchy roads it reads 2–3.6, and they read 90.7 % with 0.3 false reports per km.
//! `dispersion_memory_m` = 0 turns it off.
//!
//! # Short events
//! A block whose level in the octaves at and above `event_band_lo_cycles_per_m` is above the
//! segment's level by more than the Gamma quantile at `event_false_per_km` is held back; the run
//! goes on while the next blocks stay above the square root of that factor (hysteresis, so that
//! the first metres of a much rougher road are not cut into false events). If the run of such
//! blocks ends within `event_max_m` it was a short event: its blocks never enter the
//! fit or the change detector, every octave skips its settling length after it, and the event is
//! reported on the first decided sample at or after its start: kind, height (from the road
//! estimate: the extreme deviation from the straight line through the heights just before and
//! after it), length (where the deviation exceeds half the extreme) and distance. A longer run
//! is a change of road: its blocks are released in order and the change detector sees them.
//!
//! Speed humps need a test of their own. A 1 − cos hump 2–4 m long is smooth: almost all of its
//! slope lies below 1 cycle/m, where the short-event test does not look, and unscreened it
//! entered the fit and the change test (the suite's slow streets reported none of them). A run
//! may also start in the octaves from `hump_band_lo_cycles_per_m` up to the event band, with
//! the same factor; it then goes on while those octaves stay above the square root of it, for
//! up to `hump_max_m` (a hump and its lowest octave's ringing). A rougher road raises the event
//! octaves about as much as the hump octaves, a hump hardly: a run whose event octaves read
//! more than [`HUMP_TOP_SHARE`] of its hump octaves' level is released as a change of road. A
//! hump under `hump_min_height_m` is held out of the level but not reported, and no hump starts
//! within `hump_max_m` after an event (the road estimate rings after a deep pothole).
//!
//! # Welch variant
//! [`SpatialMode::Welch`]: the classic estimate instead — Hann-windowed periodograms of the grid
//! slope (pre-whitened, so the steep height spectrum cannot leak) on `welch_segment_m` segments
//! with 50 % overlap, Gd(n0) from each as the mean of P(n)/((2π n0)² r(n)) over the supported
//! band (r the first difference's response), averaged over a sliding `welch_window_m` window, no
//! change detection, w = 2 (reported as such), no events. Own FFT plan and buffers (allocated in
//! `new`), since the shared `psd` functions allocate per call.

// Several arrays are indexed by octave in parallel (sums, gains, masks); index loops say so.
#![allow(clippy::needless_range_loop)]

use std::collections::VecDeque;
use std::sync::Arc;

use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};

use crate::dsp::LogGrid;
use crate::dsp::filters::Biquad;
use crate::error::{Result, check_range, check_speed};
use crate::iso8608::{DEFAULT_BAND_CYCLES_PER_M, IsoClass, N0_CYCLES_PER_M, WAVINESS};
use crate::pipeline::FeatureKind;
use crate::pipeline::{ClassifierInput, RoadEvent, Roughness, RoughnessClassifier};

fn unit_scale() -> f64 {
    1.0
}

/// Which roughness statistic the classifier computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SpatialMode {
    /// Per-block octave slope energies, (Gd(n0), w) fit, level-shift detection (the default).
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
    /// Analysis band (lo, hi), cycles/m, split into contiguous octaves from hi down (at most 8;
    /// default 1/16–2.5). Each block uses the octaves its speed supports. The realworld_suite
    /// example (docs/results.md) measured 1/32 and 1/8 worse on urban and mixed drives. The top
    /// octave carries half the band's information (a Gamma shape per metre equal to its width),
    /// so the top sets how fast a change is seen: 2.5 against 2 measured +0.3 to +0.7 points on
    /// most conditions and on the team's recorded drives. The gains C_b(w) integrate the ISO
    /// band, which ends at 2.83: simulated roads hold nothing above it, a measured profile does.
    /// At 2.5 the top octave's skirt above 2.83 holds a tenth of its power, so both kinds read
    /// alike; at 2.83 (a fifth) the in-class drives read 91.0 % band-limited but 90.1 % with
    /// waves to 5 cycles/m, where 2.5 reads 90.7 / 90.9 % (the suite's `short-waves`).
    pub band_cycles_per_m: (f64, f64),
    /// Highest band edge per sample, cycles/sample (n_hi · v / fs ≤ this; default 0.375, where
    /// the Catmull–Rom interpolation onto the grid still passes 60 % of a sinusoid's power; what
    /// it loses is divided out per octave at the block's speed). With 0.25 a car sampled at
    /// 200 Hz lost the top octave above 90 km/h; the realworld_suite example measured +1.4
    /// points on highway drives and +1.7 at highway class centres with 0.375.
    pub max_cycles_per_sample: f64,
    /// Lowest temporal frequency of an octave's lower edge n_lo · v, Hz (default 0.3). The
    /// bound in use is the larger of this and `min_temporal_body_ratio` × the car's body mode.
    /// With the observer's pass and noise known per octave (`min_observer_share`,
    /// `max_noise_ratio`) this is only a floor for what a quarter-car model of a moving car
    /// does not hold far below its body mode (the body's pitch and the road's grade reach the
    /// accelerometers there): 0.2 and 0.3 measured the same on the realworld_suite example
    /// (docs/results.md); the full-size cars' old bound, 0.8 × the body mode (1.16 Hz), 1.7
    /// points less on its urban drives.
    pub min_temporal_hz: f64,
    /// Lowest temporal frequency of an octave's lower edge as a fraction of the car's body-mode
    /// frequency (default 0: no such bound). Before the observer's pass and noise were known
    /// per octave this was 0.8: below the body mode the estimate of a car with noisy sensors
    /// loses power and carries the noise, which on the 1:5 rig car read w 0.2–0.4 too low. With
    /// the pass divided out, the noise taken off and both tested per octave, the bound cost the
    /// full-size cars 1–2 points on in-class and urban drives (they read 1.2–0.5 Hz octaves
    /// cleanly) and the rig car nothing; docs/results.md has the figures.
    pub min_temporal_body_ratio: f64,
    /// Largest ratio of the sensors' noise energy in an octave to the road's for the octave
    /// still to count in a block (default 0.5; 0 = no such test). The noise's energy in each
    /// octave over speed comes from the observer (`SpatialDesign::with_observer_pass`) and is
    /// subtracted from every block; this compares it with the energy the current segment's
    /// level and waviness give the octave (a class-A road's before the first segment). A block
    /// whose octaves all fail keeps its cleanest one, so a road that gets rougher is still seen.
    /// The realworld_suite example measured 0.25, 0.5 and 1 within 0.1 point of each other and
    /// no test 0.8 points less on its `anything` drives.
    pub max_noise_ratio: f64,
    /// Smallest share of an octave's road power the observer must pass for the octave to count
    /// (default 0.5; `SpatialDesign::with_observer_pass`). Below it the estimate in that
    /// octave is mostly the observer's prior, and dividing the share out amplifies what is
    /// left of the road and the noise alike.
    pub min_observer_share: f64,
    /// Body-mode frequency of the car, Hz (0 = unknown: only `min_temporal_hz` applies). Taken
    /// from the vehicle file, so not read from settings files.
    #[serde(skip)]
    pub body_mode_hz: f64,
    /// Block length of the slope-energy statistic, m (default 1).
    pub block_m: f64,
    /// Longest average of the level on a stable stretch, m (default 75). The change detector,
    /// not this cap, is what follows class changes; the cap only bounds how long a gradual drift
    /// of roughness is smoothed. Longer averages pay on roads whose Gd(n0) lies near a class
    /// limit: on simulated roads with Gd(n0) log-uniform inside each class, 15 m gave 84–92 %,
    /// 50–60 m 90–97 % (at the geometric means both give 98–99.5 %). With the provisional
    /// changes and the low edge at 0.8 × the body mode, the realworld_suite example measured
    /// 75 m against 50 m: in-class +0.6, urban +0.3, highway +0.3, anything +0.3 points, the
    /// rest within ±0.05; 100 m: the same within 0.15, anything +0.05 more.
    pub max_average_m: f64,
    /// Longest average of the level when the older part of a stable stretch agrees with the
    /// newer, m (default 150; at or below `max_average_m`, e.g. 0, the average never goes
    /// beyond that). The average doubles from `max_average_m` up to this as long as every
    /// longer window's level lies within `extension_sigmas` standard errors of each shorter
    /// window's (Lepski's rule): a level shift too small for the change test stops the
    /// extension, a stable stretch gets the precision of the longer average. A fixed 150 m
    /// average lost on roads whose stretches differ by less than the test sees; the
    /// realworld_suite example (docs/results.md) measured 150 m with 1.5 sigmas against none:
    /// highway +0.4, in-class +0.2, urban −0.1 points over 60 drives each; 300 and 600 m the
    /// same within 0.05.
    pub extended_average_m: f64,
    /// How far, in the shorter window's standard errors of ln Gd, a longer window's level may
    /// lie and still extend the average (default 1.5; with 300 m and seeds 1–5 the suite read
    /// highway / in-class 93.71 / 91.51 % at 1 and 93.71 / 91.23 % at 2, against 93.84 / 91.46).
    pub extension_sigmas: f64,
    /// Longest stretch of the current segment the waviness is fitted on, m (default 200).
    pub waviness_window_m: f64,
    /// Standard deviation of the prior on a segment's w around the drive's waviness: the spread
    /// of w from one stretch of road to the next (default 0.15; 0 = w fixed at 2). It is the
    /// starting value; the closed segments' fits teach the drive's own (from how far each falls
    /// from the prior it was predicted by). Shrinks the fit towards the drive's waviness on
    /// short segments; on long ones the data rule. Measured with the realworld_suite example
    /// (independent IFFT roads, docs/results.md): 0 (fixed w) is best at class centres with
    /// w = 2 but loses 20 points on mixed drives with w = 1.5–2.5; 0.5 loses 7–9 points at
    /// class centres and in-class roads.
    pub waviness_prior_sd: f64,
    /// How far the waviness of a drive whose roads follow ISO's w = 2 lies from 2, standard
    /// deviation (default 0.03): the narrow part of the prior on the drive's waviness, which
    /// the closed segments' fits update. It also absorbs the small tilt a car's calibration
    /// error gives every fit of a drive.
    pub waviness_iso_sd: f64,
    /// Prior share of drives whose roads do not follow ISO's w = 2 (default 0.1): the wide
    /// part of the prior on the drive's waviness. A drive on roads of one other waviness (a
    /// network built one way) is learnt within a few segments.
    pub waviness_other_share: f64,
    /// How far from 2 the waviness of such a drive may lie, standard deviation (default 0.3).
    pub waviness_other_sd: f64,
    /// Distance over which a closed segment's waviness evidence fades from the drive's learnt
    /// waviness, m (default 1000).
    pub waviness_memory_m: f64,
    /// Distance over which the learnt dispersion of the road's level forgets, m (default 1000;
    /// 0 = the block energies are taken as exactly Gamma, dispersion 1). A measured road's local
    /// roughness wanders about its level (patches, repairs, wear) far more than a stationary
    /// Gaussian road's block energies scatter; the change test's likelihood ratio and the
    /// average's extension are then divided by the learnt dispersion φ (quasi-likelihood), so
    /// that every patch is not taken for a change of road, and an event is reported only if it
    /// stands out φ times more than on a stationary road. φ comes from the scatter of 10 m
    /// levels one chunk apart inside decided segments, never across a detected change.
    pub dispersion_memory_m: f64,
    /// Blocks searched for a level shift, m (default 150, as far back as the level's longest
    /// average `extended_average_m`, so that any shift inside the averaged road is tested and
    /// not only guarded by the extension's agreement test). A small shift, the kind between two
    /// in-class stretches, shows only with many blocks on both sides. The realworld_suite example
    /// (docs/results.md) measured 150 against 60: highway +0.23, in-class +0.26, anything +0.35,
    /// urban +0.08 points, class centres −0.04, every condition within −0.14…+0.35; the change
    /// test's splits cost 20 per sample of the block's work, so a block's fit reaches the
    /// decisions a few samples later.
    pub history_m: f64,
    /// Tolerated false change detections per km of road without changes (default 1).
    pub false_alarms_per_km: f64,
    /// Tolerated false provisional changes per km (default 30; 0 = none). A level shift whose
    /// ratio passes this lower threshold but not the change threshold decides the samples
    /// after its split that are still in the look-ahead, without restarting the segment (so a
    /// false one costs a few metres of decisions, not the segment's waviness fit); it is dropped
    /// at the next block unless seen again, and a confirmed change replaces it. The
    /// realworld_suite example (docs/results.md) measured +0.2 to +0.4 points at urban speeds;
    /// lowering `false_alarms_per_km` itself to 30 gained less on centre (+0.3) and loses at
    /// higher rates (200: −0.4 centre, −0.8 waviness).
    pub provisional_false_alarms_per_km: f64,
    /// Distance that must be covered after the start of a segment before it is decided, m
    /// (default 2: at least two blocks).
    pub min_average_m: f64,
    /// Look-ahead of the decision, s (default 0.45; with the Kalman smoother's 0.05 s the total
    /// is the 0.5 s budget; 0 = strictly causal; at most 60, for replays and maps). Lets the
    /// decision boundary sit on a detected change instead of a detection delay after it. A
    /// consumer that can wait (a map, a replay) gains from more: the realworld_suite example
    /// (docs/results.md) read class centres / in-class / urban / highway 98.35 / 91.48 / 86.68
    /// / 93.87 % at 0.45 s, 98.68 / 92.28 / 87.71 / 94.40 at 1 s and 98.77 / 92.98 / 88.86 /
    /// 94.70 at 2 s.
    pub lookahead_s: f64,
    /// For a replay or a map (default false: the live rule, the latest level at the
    /// look-ahead): a sample is decided with the level of its stretch, read within the
    /// look-ahead and before the stretch's end, whose average holds it, the longest such and
    /// of those the one centred nearest it; with none, the stretch's latest (once closed, its
    /// final fit). A longer look-ahead alone reads the level further on, which leaves the
    /// sample behind: on the realworld_suite example's highway drives (true road, sedan, 30
    /// seeds) 10 s read 0.5 points less than 5 s, and 20 s 1.1 less.
    pub centred_level: bool,
    /// Below this speed the car is standing still and no class is given, m/s (default 1).
    pub min_speed_mps: f64,
    /// Distance after an invalid road sample whose blocks are discarded (filter settling), m
    /// (default 2).
    pub settle_m: f64,
    /// Octaves at and above this frequency make the short-event test, cycles/m (default 1: the
    /// top octave; potholes, joints and short bumps are mostly above it).
    pub event_band_lo_cycles_per_m: f64,
    /// Octaves from this frequency up to `event_band_lo_cycles_per_m` make the hump test,
    /// cycles/m (default 0.15: the three octaves below the top one). A speed hump is smooth: a
    /// 1 − cos hump L long holds almost all of its slope below 2/L, under the short-event
    /// octaves, and one of 2–4 m is tens to hundreds of times a class-B road's energy here.
    pub hump_band_lo_cycles_per_m: f64,
    /// Longest run of blocks outlying in the hump octaves that is still one event (a speed
    /// hump, a dip, a crossing), m (default 12: a 4 m hump and the 6.4 m the lowest hump
    /// octave rings after it; 0 = no hump test). A longer run, or one that reads as high in
    /// the short-event octaves as in the hump octaves, is a change of road.
    pub hump_max_m: f64,
    /// Least height of a hump that is reported, m of full-size road (default 0.03). Speed
    /// humps and cushions are 5–10 cm; a smooth rise or dip of 1–2 cm over a few metres is the
    /// road's own long waves, or at walking pace the road estimate's error. Held out of the
    /// level either way.
    pub hump_min_height_m: f64,
    /// Tolerated false event reports per km of road without events (default 0.5).
    pub event_false_per_km: f64,
    /// Longest run of outlying blocks that is still a short event, m (default 3; a longer run is
    /// a change of road). Also the delay a detected change to a much rougher road can take. The
    /// realworld_suite example measured 2 and 1 against 3: +0.03 / +0.1 points at class
    /// centres, but the samples over potholes fell from 94.7 % to 90.6 / 73.9 %.
    pub event_max_m: f64,
    /// Geometric scale of the roads relative to full size (0.2 for a 1:5 rig; default 1). Taken
    /// from the vehicle file, so not read from settings files.
    #[serde(skip, default = "crate::classify::spatial_classifier::unit_scale")]
    pub road_scale: f64,
    /// Welch mode: segment length, m (default 4).
    pub welch_segment_m: f64,
    /// Welch mode: averaging window, m (default 15).
    pub welch_window_m: f64,
}

impl SpatialClassifierSettings {
    /// These settings decided as a replay or a map can and a live car cannot: each sample from
    /// its stretch's level averaged about it (`centred_level`), read up to
    /// [`SMOOTHED_LOOKAHEAD_S`] after it.
    pub fn smoothed(mut self) -> Self {
        self.lookahead_s = SMOOTHED_LOOKAHEAD_S;
        self.centred_level = true;
        self
    }

    /// The lowest temporal frequency an octave's lower edge may have, Hz: `min_temporal_hz`,
    /// raised to `min_temporal_body_ratio` × `body_mode_hz` when the body mode is known.
    pub fn min_temporal(&self) -> f64 {
        self.min_temporal_hz
            .max(self.min_temporal_body_ratio * self.body_mode_hz)
    }
}

impl Default for SpatialClassifierSettings {
    fn default() -> Self {
        SpatialClassifierSettings {
            mode: SpatialMode::SlopeEnergy,
            grid_spacing_m: 0.05,
            band_cycles_per_m: (1.0 / 16.0, 2.5),
            max_cycles_per_sample: 0.375,
            min_temporal_hz: 0.3,
            min_temporal_body_ratio: 0.0,
            max_noise_ratio: 0.5,
            min_observer_share: 0.5,
            body_mode_hz: 0.0,
            block_m: 1.0,
            max_average_m: 75.0,
            extended_average_m: 150.0,
            extension_sigmas: 1.5,
            waviness_window_m: 200.0,
            waviness_prior_sd: 0.15,
            waviness_iso_sd: 0.03,
            waviness_other_share: 0.1,
            waviness_other_sd: 0.3,
            waviness_memory_m: 1000.0,
            dispersion_memory_m: 1000.0,
            history_m: 150.0,
            false_alarms_per_km: 1.0,
            provisional_false_alarms_per_km: 30.0,
            min_average_m: 2.0,
            lookahead_s: 0.45,
            centred_level: false,
            min_speed_mps: 1.0,
            settle_m: 2.0,
            event_band_lo_cycles_per_m: 1.0,
            hump_band_lo_cycles_per_m: 0.15,
            hump_max_m: 12.0,
            hump_min_height_m: 0.03,
            event_false_per_km: 0.5,
            event_max_m: 3.0,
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
            (0.4 / self.grid_spacing_m).min(lo * 2f64.powi(MAX_OCT as i32) * (1.0 + 1e-9)),
            "2 × lo .. min(0.4 / grid_spacing_m, 256 × lo) cycles/m (at most 8 octaves)",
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
            "min_temporal_body_ratio",
            self.min_temporal_body_ratio,
            0.0,
            10.0,
            "0 .. 10 (fraction of the body-mode frequency)",
        )?;
        check_range(
            "max_noise_ratio",
            self.max_noise_ratio,
            0.0,
            100.0,
            "0 .. 100 (noise over road energy; 0 = no test)",
        )?;
        check_range(
            "min_observer_share",
            self.min_observer_share,
            0.0,
            1.0,
            "0 .. 1 (share of the road's power)",
        )?;
        check_range("body_mode_hz", self.body_mode_hz, 0.0, 1e3, "0 .. 1000 Hz")?;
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
            "waviness_window_m",
            self.waviness_window_m,
            self.block_m,
            1e4,
            "block_m .. 10 km",
        )?;
        check_range(
            "waviness_prior_sd",
            self.waviness_prior_sd,
            0.0,
            10.0,
            "0 (w fixed at 2) .. 10",
        )?;
        check_range(
            "waviness_iso_sd",
            self.waviness_iso_sd,
            1e-3,
            1.0,
            "0.001 .. 1",
        )?;
        check_range(
            "waviness_other_share",
            self.waviness_other_share,
            0.0,
            1.0,
            "0 .. 1",
        )?;
        check_range(
            "waviness_other_sd",
            self.waviness_other_sd,
            1e-3,
            1.0,
            "0.001 .. 1",
        )?;
        if self.dispersion_memory_m != 0.0 {
            check_range(
                "dispersion_memory_m",
                self.dispersion_memory_m,
                DISPERSION_CHUNK_M,
                1e6,
                "0 (off) or 10 .. 1e6 m",
            )?;
        }
        check_range(
            "waviness_memory_m",
            self.waviness_memory_m,
            1.0,
            1e6,
            "1 m .. 1000 km",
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
        if self.provisional_false_alarms_per_km != 0.0 {
            check_range(
                "provisional_false_alarms_per_km",
                self.provisional_false_alarms_per_km,
                self.false_alarms_per_km,
                1e3,
                "0 (none) or false_alarms_per_km .. 1000 per km",
            )?;
        }
        check_range(
            "min_average_m",
            self.min_average_m,
            0.0,
            self.max_average_m,
            "0 .. max_average_m",
        )?;
        check_range(
            "extended_average_m",
            self.extended_average_m,
            0.0,
            1e4,
            "0 .. 10 km",
        )?;
        check_range(
            "extension_sigmas",
            self.extension_sigmas,
            0.0,
            100.0,
            "0 .. 100",
        )?;
        check_range("lookahead_s", self.lookahead_s, 0.0, 60.0, "0 .. 60 s")?;
        check_speed("min_speed_mps", self.min_speed_mps)?;
        check_range("settle_m", self.settle_m, 0.0, 1e3, "0 .. 1000 m")?;
        check_range(
            "event_band_lo_cycles_per_m",
            self.event_band_lo_cycles_per_m,
            lo,
            hi / 2.0,
            "band lo .. band hi / 2 cycles/m",
        )?;
        check_range(
            "hump_band_lo_cycles_per_m",
            self.hump_band_lo_cycles_per_m,
            1e-3,
            self.event_band_lo_cycles_per_m,
            "0.001 .. event_band_lo_cycles_per_m (below the band: from the band's bottom)",
        )?;
        check_range(
            "hump_max_m",
            self.hump_max_m,
            0.0,
            (MAX_HELD as f64) * self.block_m,
            "0 .. 16 blocks",
        )?;
        check_range(
            "hump_min_height_m",
            self.hump_min_height_m,
            0.0,
            1.0,
            "0 .. 1 m",
        )?;
        check_range(
            "event_false_per_km",
            self.event_false_per_km,
            1e-9,
            1e3,
            "1e-9 .. 1000 per km",
        )?;
        check_range(
            "event_max_m",
            self.event_max_m,
            0.0,
            (MAX_HELD as f64) * self.block_m,
            "0 .. 16 blocks",
        )?;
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

/// Most octaves in the bank.
const MAX_OCT: usize = 8;
/// Waviness grid of the gain tables: W_MIN + i·W_STEP, i < N_W (1.0 ..= 3.0).
const W_MIN: f64 = 1.0;
const W_STEP: f64 = 0.01;
const N_W: usize = 201;
/// Steps of the waviness grid between exact powers in `Octave::new`.
const EXP_ANCHOR: usize = 50;
/// Stride of the coarse waviness search (N_W − 1 must be a multiple of it).
const W_COARSE: usize = 5;
/// Most blocks held back as a possible short event.
const MAX_HELD: usize = 16;

/// Room for screened blocks waiting to enter the ring: a released run of held blocks and the
/// blocks still queued before it, so that a release does not force all the queued work into
/// one step.
const TO_PUSH_CAP: usize = 2 * MAX_HELD + 2;
/// How many outputs of `finish_block` may wait for the event test.
const INCOMING_CAP: usize = MAX_HELD + 2;

/// Largest share of its level in the hump octaves a held hump may read in the event octaves
/// (summed over the run). A rougher road raises both about alike (1 on w = 2 roads, 0.45 from
/// w 1.8 to 2.3); the suite's humps read 0.01–0.1.
const HUMP_TOP_SHARE: f64 = 0.25;

/// Decided segments kept for the samples still in the look-ahead, per 2 s of it (at least
/// once). A step down is often seen as a burst of changes one block apart while the octaves'
/// ringing decays (five within 5 m on the suite's class-centre drives): with four kept, a
/// burst left the samples before it without a class, for up to the whole look-ahead (1.8 s of
/// every such burst at 2 s). A 30 s look-ahead with 16 read urban drives 1 point lower than
/// 20 s: the samples' own segments had been dropped.
const SEGMENT_HISTORY: usize = 16;
/// Look-ahead each [`SEGMENT_HISTORY`] segments are kept for, s.
const SEGMENT_HISTORY_S: f64 = 2.0;

/// `lookahead_s` of a smoothed decision (a replay, a map; `SpatialClassifierSettings::smoothed`):
/// the level's longest average, centred, is 75 m ahead, 3.75 s at 20 m/s.
pub const SMOOTHED_LOOKAHEAD_S: f64 = 30.0;

/// Fastest speed the look-ahead's queues are sized for, m/s (180 km/h): the levels kept for
/// `centred_level` (at more, the oldest are overwritten sooner and a sample falls back on its
/// stretch's latest level) and the events waiting for their sample (one per block at most).
const LOOKAHEAD_MAX_SPEED_MPS: f64 = 50.0;
/// Most levels kept for `centred_level` (a 60 s look-ahead at 50 m/s over 1 m blocks).
const MAX_SNAPSHOTS: usize = 3000;

/// Most doublings of the level's average beyond `max_average_m` (see `extended_average_m`):
/// a bound on the work per block (from the default 75 m, eight reach 19 km).
const MAX_EXTENSIONS: usize = 8;
/// Blocks that may wait for the event test before the queued work catches up within one step.
const WORK_SLACK: usize = 2;
/// Blocks of the current segment before the event test starts.
const EVENT_MIN_BLOCKS: usize = 5;
/// Settling length of an octave's filter, in its longest wavelengths. One is what the block
/// energies around steps down measured (every octave at the new level within one wavelength of
/// its lower edge, the lowest within 0.6); the realworld_suite example against two: urban
/// +0.7, highway +0.3, anything +0.6, tyre stiffness ±15 % +0.2, class centres −0.04.
const SETTLE_WAVELENGTHS: f64 = 1.0;
/// Splits of the change test scanned per unit of block work (see `work`).
const SCAN_CHUNK: usize = 20;
/// Wavelengths of an octave's lower edge after a step down over which the change test leaves
/// the octave out (see `change_test_scan`).
const CHANGE_RING_WAVELENGTHS: f64 = 1.0;
const Q_BUTTER4: [f64; 2] = [0.541_196_100_146_197, 1.306_562_964_876_376_7];

/// Points of an octave's interpolation-loss table (octave top 0 ..= 0.5 cycles/sample).
const N_U: usize = 33;
/// Points of the Catmull–Rom power response table (0 ..= 1 cycle/sample).
const N_F: usize = 257;
/// Floor of the interpolation correction: where less passes, the octave is not supported anyway.
const MIN_INTERP_PASS: f64 = 0.3;

fn u_of(i: usize) -> f64 {
    0.5 * i as f64 / (N_U - 1) as f64
}

/// |K(f)|² of the Catmull–Rom (Keys, a = −½) kernel on f = i/(N_F − 1) cycles/sample: the power
/// a sinusoid keeps when samples are interpolated onto the distance grid (the rest goes to
/// images above the sample rate's Nyquist, which the octave low-passes remove).
fn catmull_rom_power_table() -> [f64; N_F] {
    // K(f) = 2 ∫₀² k(t) cos(2π f t) dt, Simpson on each polynomial piece.
    let kernel = |t: f64| {
        if t < 1.0 {
            1.5 * t * t * t - 2.5 * t * t + 1.0
        } else {
            -0.5 * t * t * t + 2.5 * t * t - 4.0 * t + 2.0
        }
    };
    const STEPS: usize = 100;
    let h = 1.0 / STEPS as f64;
    std::array::from_fn(|i| {
        let f = i as f64 / (N_F - 1) as f64;
        let mut k = 0.0;
        for piece in 0..2 {
            for j in 0..=STEPS {
                let t = piece as f64 + j as f64 * h;
                let wgt = if j == 0 || j == STEPS {
                    1.0
                } else if j % 2 == 1 {
                    4.0
                } else {
                    2.0
                };
                k += wgt * kernel(t) * (std::f64::consts::TAU * f * t).cos();
            }
        }
        let k = 2.0 * k * h / 3.0;
        k * k
    })
}

/// |K(f)|² from the table, linear in f; 0 beyond one cycle per sample.
fn interpolated_power(table: &[f64; N_F], f: f64) -> f64 {
    let pos = f * (N_F - 1) as f64;
    if pos >= (N_F - 1) as f64 {
        return 0.0;
    }
    let i = pos.floor() as usize;
    let r = pos - i as f64;
    table[i] * (1.0 - r) + table[i + 1] * r
}

fn w_of(i: usize) -> f64 {
    W_MIN + W_STEP * i as f64
}

/// The grid index nearest to w = 2.
fn w2_index() -> usize {
    ((WAVINESS - W_MIN) / W_STEP).round() as usize
}

/// The grid index nearest to `w` (clamped to the grid).
fn w_index(w: f64) -> usize {
    if w.is_nan() {
        return w2_index();
    }
    (((w - W_MIN) / W_STEP).round().max(0.0) as usize).min(N_W - 1)
}

/// Power gains at `n` cycles/m of an octave's statistic on a grid of spacing `dx`: the slope
/// (the grid's first difference, |D|²) and the octave's filter sections (|H|²).
fn slope_filter_power(sections: &[Biquad; 3], n: f64, dx: f64) -> (f64, f64) {
    let theta = std::f64::consts::TAU * n * dx;
    let d2 = (2.0 * (std::f64::consts::PI * n * dx).sin() / dx).powi(2);
    let h2: f64 = sections.iter().map(|s| s.power(theta)).product();
    (d2, h2)
}

/// One octave of the bank: coefficients and what follows from them (config, not state).
#[derive(Debug, Clone, PartialEq)]
struct Octave {
    lo: f64,
    hi: f64,
    sections: [Biquad; 3],
    /// ln C_b(w) on the w grid: E[s_f²] = Gd(n0) · C_b(w).
    ln_gain: [f64; N_W],
    /// 1 / C_b(w).
    inv_gain: [f64; N_W],
    /// Gamma shape of one metre's mean square (at w = 2).
    kappa_per_m: f64,
    /// Settling length of the filter, m.
    settle_m: f64,
    /// Share of the octave's slope power (w = 2) the Catmull–Rom interpolation passes, on the
    /// grid u = i/(N_U − 1) · 0.5 of the octave top's cycles per sample (u = hi · v / fs).
    interp_pass: [f64; N_U],
}

impl Octave {
    fn new(lo: f64, hi: f64, dx: f64, interp_power: &[f64; N_F]) -> Octave {
        let sections = [
            Biquad::highpass(lo * dx, std::f64::consts::FRAC_1_SQRT_2),
            Biquad::lowpass(hi * dx, Q_BUTTER4[0]),
            Biquad::lowpass(hi * dx, Q_BUTTER4[1]),
        ];
        // C_b(w) = ∫ (n/n0)^-w |D(n)|² |H(n)|² dn over the ISO band, integrated in log n
        // (Simpson); the response part is computed once per n, the power per w.
        let (a, b) = DEFAULT_BAND_CYCLES_PER_M;
        let steps = 1200;
        let (la, lb) = (a.ln(), b.ln());
        let hstep = (lb - la) / steps as f64;
        let mut s1 = [0.0; N_W];
        let mut s2 = 0.0;
        let mut passed = [0.0; N_U];
        let i2 = w2_index();
        for i in 0..=steps {
            let ln_n = la + hstep * i as f64;
            let n = ln_n.exp();
            let (d2, h2) = slope_filter_power(&sections, n, dx);
            let simpson = if i == 0 || i == steps {
                1.0
            } else if i % 2 == 1 {
                4.0
            } else {
                2.0
            };
            let ln_ratio = ln_n - N0_CYCLES_PER_M.ln();
            // dn = n d(ln n)
            let base = simpson * d2 * h2 * n;
            // (n/n0)^-w over the waviness grid by a product per step, anchored by an exact
            // power every EXP_ANCHOR steps (the rounding stays within ≈ 1e-14): 201 powers
            // per point and octave were half of the design's time.
            let step = (-W_STEP * ln_ratio).exp();
            let mut g = 1.0;
            for (wi, s) in s1.iter_mut().enumerate() {
                g = if wi % EXP_ANCHOR == 0 {
                    (-w_of(wi) * ln_ratio).exp()
                } else {
                    g * step
                };
                *s += base * g;
                if wi == i2 {
                    s2 += base * g * g * d2 * h2;
                    for (ui, p) in passed.iter_mut().enumerate() {
                        *p += base * g * interpolated_power(interp_power, n / hi * u_of(ui));
                    }
                }
            }
        }
        let mut ln_gain = [0.0; N_W];
        let mut inv_gain = [0.0; N_W];
        for wi in 0..N_W {
            let c = s1[wi] * hstep / 3.0;
            ln_gain[wi] = c.ln();
            inv_gain[wi] = 1.0 / c;
        }
        let gain2 = s1[i2] * hstep / 3.0;
        let g2 = s2 * hstep / 3.0;
        let interp_pass = passed.map(|p| (p / s1[i2]).clamp(MIN_INTERP_PASS, 1.0));
        Octave {
            lo,
            hi,
            sections,
            ln_gain,
            inv_gain,
            kappa_per_m: gain2 * gain2 / g2,
            settle_m: SETTLE_WAVELENGTHS / lo,
            interp_pass,
        }
    }

    /// Gamma shape κ_b of a block of `len_m` metres (κ per metre · length).
    fn shape(&self, len_m: f64) -> f64 {
        self.kappa_per_m * len_m
    }

    /// Share of the octave's power that survives the interpolation onto the grid at speed `v`
    /// (samples at `fs`), linear in the table.
    fn interp_pass_at(&self, v: f64, fs: f64) -> f64 {
        let pos = (self.hi * v / fs / 0.5 * (N_U - 1) as f64).clamp(0.0, (N_U - 1) as f64);
        let i = (pos.floor() as usize).min(N_U - 2);
        let f = pos - i as f64;
        self.interp_pass[i] * (1.0 - f) + self.interp_pass[i + 1] * f
    }

    fn supported(&self, v_min: f64, v_max: f64, fs: f64, s: &SpatialClassifierSettings) -> bool {
        self.hi * v_max <= s.max_cycles_per_sample * fs && self.lo * v_min >= s.min_temporal()
    }
}
/// κ_eff / Σκ_b of the combined level Y = Σ_b κ_b E_b/C_b / Σκ_b at w = 2, where
/// Cov(E_b, E_c)·L = ∫ G_b G_c dn (Gaussian road; phases of the two filters ignored, which
/// makes the correction conservative): κ_eff = (Σκ)² / Σ_bc κ_b κ_c X_bc/(C_b C_c).
fn overlap_factor(octaves: &[Octave], dx: f64) -> f64 {
    let m = octaves.len();
    let (a, b) = DEFAULT_BAND_CYCLES_PER_M;
    let steps = 1200;
    let (la, lb) = (a.ln(), b.ln());
    let hstep = (lb - la) / steps as f64;
    let i2 = w2_index();
    let mut x = [[0.0; MAX_OCT]; MAX_OCT];
    let mut g = [0.0; MAX_OCT];
    for i in 0..=steps {
        let n = (la + hstep * i as f64).exp();
        let simpson = if i == 0 || i == steps {
            1.0
        } else if i % 2 == 1 {
            4.0
        } else {
            2.0
        };
        for (gb, o) in g.iter_mut().zip(octaves) {
            let (d2, h2) = slope_filter_power(&o.sections, n, dx);
            *gb = (N0_CYCLES_PER_M / n).powi(2) * d2 * h2;
        }
        for bi in 0..m {
            for ci in 0..m {
                x[bi][ci] += simpson * g[bi] * g[ci] * n * hstep / 3.0;
            }
        }
    }
    let k_sum: f64 = octaves.iter().map(|o| o.kappa_per_m).sum();
    let mut var = 0.0;
    for (bi, ob) in octaves.iter().enumerate() {
        for (ci, oc) in octaves.iter().enumerate() {
            var += ob.kappa_per_m * oc.kappa_per_m * x[bi][ci] * ob.inv_gain[i2] * oc.inv_gain[i2];
        }
    }
    if var > 0.0 && k_sum > 0.0 {
        (k_sum * k_sum / var / k_sum).clamp(0.05, 1.0)
    } else {
        1.0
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

/// One finished block: per-octave mean squares (slope energy mode) or one Gd(n0) estimate with
/// its Gamma shape (Welch mode).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Block {
    /// Mean square of each octave's output over the block.
    e: [f64; MAX_OCT],
    /// Octaves whose value may be used (bit b = octave b).
    mask: u8,
    /// Length of the block, m.
    len_m: f64,
    /// Distance at the block's start, m.
    x_start: f64,
    /// Gamma shape of each octave's value, κ_b = κ per metre · length (0 outside `mask`): set
    /// as the block enters the ring, so that the running sums, the summed pools and the change
    /// test only add.
    k: [f64; MAX_OCT],
    /// κ_b · e_b per octave (0 outside `mask`).
    ke: [f64; MAX_OCT],
    /// Welch mode: the segment's Gd(n0) estimate and its Gamma shape.
    gd: f64,
    kappa: f64,
    /// Welch mode: lowest and highest octave of the band used.
    oct_lo: u8,
    oct_hi: u8,
}

/// Blocks queued between `finish_block` and the fits (see [`SpatialClassifier::work`]).
#[derive(Debug, Clone)]
struct BlockWork {
    /// Output of `finish_block`, waiting for the event test: at most [`INCOMING_CAP`], room
    /// for which is allocated once.
    incoming: VecDeque<Screen>,
    /// Screened blocks waiting to enter the ring (a released run of held blocks comes as
    /// several): at most [`TO_PUSH_CAP`], room for which is allocated once.
    to_push: VecDeque<Block>,
    /// Where the newest stored block is in its change test and fit.
    phase: Phase,
    /// The old segment's blocks [start, end) and start distance, after a change.
    old: (usize, usize, f64),
    /// The change test in progress.
    scan: ChangeScan,
    /// The statistics pooled, and the waviness index fitted, in the previous unit.
    pooled: Pooled,
    wi: usize,
    /// The blocks [from, to) and start distance the second half of the pooling covers.
    pool_rest: (usize, usize, f64),
}

impl Default for BlockWork {
    fn default() -> Self {
        BlockWork {
            incoming: VecDeque::with_capacity(INCOMING_CAP),
            to_push: VecDeque::with_capacity(TO_PUSH_CAP),
            phase: Phase::Idle,
            old: (0, 0, 0.0),
            scan: ChangeScan::default(),
            pooled: Pooled::default(),
            pool_rest: (0, 0, 0.0),
            wi: w2_index(),
        }
    }
}

/// A change test spread over two work units: totals, the splits scanned so far and the best.
#[derive(Debug, Clone, Copy, Default)]
struct ChangeScan {
    /// First block searched (absolute index) and how many.
    start: usize,
    n: usize,
    /// Waviness index the block levels are taken at.
    wi: usize,
    /// K ln Ḡ over every block searched.
    full: f64,
    next_j: usize,
    best: f64,
    best_j: usize,
    /// Level after the best split (block levels at `wi`, every octave, settled or not).
    best_g2: f64,
}

/// Running totals of the change test over the blocks before a split: per octave, Σ κ and
/// Σ κ·E/C(w), and both over every octave.
#[derive(Debug, Clone, Copy, Default)]
struct ChangePrefix {
    k: [f64; MAX_OCT],
    y: [f64; MAX_OCT],
    k_all: f64,
    y_all: f64,
}

/// How far under the best ratio so far a split's bound must lie for the split to be skipped:
/// far above the rounding of the ratio (≈ 1e-11 for shapes of hundreds and levels of e^±30).
const LR_BOUND_MARGIN: f64 = 1e-6;

/// K ln G of the change test's likelihood (0 for an empty side).
fn k_ln_g(k: f64, g: f64) -> f64 {
    if k > 0.0 && g > 0.0 { k * g.ln() } else { 0.0 }
}

/// What `finish_block` hands to the event test.
// The queue is a fixed array on the per-sample path: boxing the block would allocate.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
enum Screen {
    Block(Block),
    /// A block of invalid samples: a held run ends without being an event.
    Gap,
}

/// The newest stored block's progress: each step below is one unit of work.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Idle,
    /// Stored; the change test is next (its sums over the blocks searched).
    Detect,
    /// The change test's splits, a chunk per unit, then its decision.
    DetectRest,
    /// A segment's fit: the statistics its waviness is fitted on, the waviness, the level.
    /// After a change the old segment's final fit comes first, then the current one's.
    Pool(Fit),
    /// The second half of the blocks the waviness is fitted on.
    PoolRest(Fit),
    Waviness(Fit),
    Level(Fit),
    /// The old segment's waviness evidence added to the drive's (after its final fit).
    Learn,
}

/// Which segment a fit unit is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Fit {
    /// The segment a detected change has just ended (its blocks up to the split).
    Old,
    /// The current segment.
    Current,
}

/// The part of a decision that depends on the segment only, not on the sample's speed.
#[derive(Debug, Clone, Copy, PartialEq)]
struct SegmentDecision {
    /// Gd(n0) at full road scale, m³.
    gd: f64,
    class: Option<IsoClass>,
    w: f64,
    /// RMS road height over the band, m (at the rig's scale).
    amplitude_m: f64,
    /// Band centre, cycles/m.
    n_c: f64,
    /// (n_c/n0)^-w.
    shape: f64,
}

/// A decided stretch: from `x_start` on, level `gd` (0 = not decidable yet) and waviness `w`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Segment {
    x_start: f64,
    /// Start of the road the level averages (the segment's start or later).
    x_from: f64,
    gd: f64,
    /// Index into the waviness grid.
    wi: usize,
    /// Lowest and highest octave the level used.
    oct_lo: usize,
    oct_hi: usize,
    /// The level is the change test's, from blocks right after the split whose octaves have
    /// not settled yet; the segment's own fit replaces it once one has.
    interim: bool,
}

/// Welch mode's design: the FFT plan and the window of one segment.
struct WelchDesign {
    fft: Arc<dyn Fft<f64>>,
    window: Vec<f64>,
    /// Σ w².
    window_power: f64,
    hop: usize,
}

/// Welch mode's buffers, one corner's (allocated with the classifier).
#[derive(Clone)]
struct WelchState {
    /// Ring of the latest grid slopes, one segment long.
    ring: Vec<f64>,
    pos: usize,
    filled: usize,
    since_hop: usize,
    buf: Vec<Complex<f64>>,
    scratch: Vec<Complex<f64>>,
}

impl WelchState {
    fn new(d: &WelchDesign) -> WelchState {
        let n = d.window.len();
        WelchState {
            ring: vec![0.0; n],
            pos: 0,
            filled: 0,
            since_hop: 0,
            buf: vec![Complex::new(0.0, 0.0); n],
            scratch: vec![Complex::new(0.0, 0.0); d.fft.get_inplace_scratch_len()],
        }
    }
}

/// Half-width of the three-point quadratic through a closed segment's waviness likelihood,
/// grid steps (0.05 in w).
const W_LEARN_STEPS: usize = 5;

/// Length of the neighbouring levels the dispersion compares, m.
const DISPERSION_CHUNK_M: f64 = 10.0;
/// Chunk pairs held until the change test can no longer split inside them.
const DISPERSION_PENDING: usize = 16;
/// Weight of the prior dispersion 1, in chunk pairs.
const DISPERSION_PRIOR_PAIRS: f64 = 20.0;
/// Cap on one pair's statistic: a change the test did not see must not dominate.
const DISPERSION_PAIR_MAX: f64 = 50.0;
/// φ is the pairs' mean this many of its standard errors down (at least 1). The mean itself
/// read up to 1.1 on the suite's stationary in-class roads, where small changes go unseen, and
/// cost them 0.1–0.16 points; one standard error down keeps them at 1 and about three quarters
/// of the gain on patchy roads.
const DISPERSION_SIGMAS: f64 = 1.0;

/// The learnt dispersion φ of the block energies about their segment's level: how much more
/// the levels of 10 m chunks one chunk apart scatter than Gamma energies of their shapes would.
/// Each pair of chunks gives t = (g₂ − g₁)² / (ḡ² (1/k₁ + 1/k₂)), E t ≈ 1 on a stationary
/// Gaussian road (ḡ the pair's pooled level, k their Gamma shapes); φ is the faded mean of t
/// with a prior of 1, taken one standard error down and never below 1. A pair is held until
/// the change test can no longer split inside it, and dropped if it did: a detected change is
/// not dispersion.
#[derive(Debug, Clone, Copy)]
struct Dispersion {
    /// The chunk being filled: shape, shape × level, blocks with data.
    chunk: (f64, f64, usize),
    /// First block of the chunk being filled.
    chunk_start: usize,
    /// The last complete chunk of the same segment: shape, shape × level, first block.
    last: Option<(f64, f64, usize)>,
    /// The chunk before `last`, which a new chunk is compared with: neighbouring chunks share
    /// the band-pass filters' memory, which read a stationary road's scatter as 0.7–0.9 of
    /// Gamma's at 10 m; one chunk apart it reads 0.75–1.07.
    before_last: Option<(f64, f64, usize)>,
    /// Pairs not yet committed: statistic, first block, end block (exclusive).
    pending: [(f64, usize, usize); DISPERSION_PENDING],
    pending_len: usize,
    /// Faded sums of the committed pairs' statistics and their number.
    sum: f64,
    count: f64,
    phi: f64,
}

impl Dispersion {
    fn new() -> Dispersion {
        Dispersion {
            chunk: (0.0, 0.0, 0),
            chunk_start: 0,
            last: None,
            before_last: None,
            pending: [(0.0, 0, 0); DISPERSION_PENDING],
            pending_len: 0,
            sum: 0.0,
            count: 0.0,
            phi: 1.0,
        }
    }

    /// Adds block `abs` (shape `k`, shape × level `y` at the segment's waviness).
    fn add_block(&mut self, abs: usize, k: f64, y: f64, chunk_blocks: usize) {
        if !(k > 0.0 && y.is_finite() && y >= 0.0) {
            return;
        }
        if self.chunk.2 == 0 {
            self.chunk_start = abs;
        }
        self.chunk = (self.chunk.0 + k, self.chunk.1 + y, self.chunk.2 + 1);
        if self.chunk.2 < chunk_blocks {
            return;
        }
        let (k2, y2, _) = self.chunk;
        if let Some((k1, y1, start)) = self.before_last {
            let g = (y1 + y2) / (k1 + k2);
            let t = (y2 / k2 - y1 / k1).powi(2) / (g * g * (1.0 / k1 + 1.0 / k2));
            if t.is_finite() {
                if self.pending_len == DISPERSION_PENDING {
                    self.pending.copy_within(1.., 0);
                    self.pending_len -= 1;
                }
                self.pending[self.pending_len] = (t.min(DISPERSION_PAIR_MAX), start, abs + 1);
                self.pending_len += 1;
            }
        }
        self.before_last = self.last;
        self.last = Some((k2, y2, self.chunk_start));
        self.chunk = (0.0, 0.0, 0);
    }

    /// Commits the pairs that ended at least `settled` blocks before `n_blocks`.
    fn commit(&mut self, n_blocks: usize, settled: usize, fade: f64) {
        let mut kept = 0;
        for i in 0..self.pending_len {
            let pair = self.pending[i];
            if pair.2 + settled <= n_blocks {
                self.sum = self.sum * fade + pair.0;
                self.count = self.count * fade + 1.0;
            } else {
                self.pending[kept] = pair;
                kept += 1;
            }
        }
        let committed = kept < self.pending_len;
        self.pending_len = kept;
        if !committed {
            return;
        }
        // The mean's lower bound one standard error down (a χ²₁ mean's is √(2/n) of it).
        let n = self.count + DISPERSION_PRIOR_PAIRS;
        let mean = (self.sum + DISPERSION_PRIOR_PAIRS) / n;
        self.phi = (mean * (1.0 - DISPERSION_SIGMAS * (2.0 / n).sqrt())).max(1.0);
    }

    /// A change detected at block `split`: the pairs within `margin` blocks of it are dropped
    /// and the chunks start again.
    fn split(&mut self, split: usize, margin: usize) {
        let mut kept = 0;
        for i in 0..self.pending_len {
            let pair = self.pending[i];
            if !(pair.1 <= split + margin && split <= pair.2 + margin) {
                self.pending[kept] = pair;
                kept += 1;
            }
        }
        self.pending_len = kept;
        self.last = None;
        self.before_last = None;
        self.chunk = (0.0, 0.0, 0);
    }
}

/// The waviness the roads of this drive share, learnt from the closed segments: a
/// hierarchical prior. Each stretch's w is the drive's plus a spread; the drive's is ISO's 2
/// up to a small scatter for most drives and anywhere near it for a share of them (a mixture
/// prior, so that the fits' small common tilt from a calibration error is not learnt as the
/// road's while a road network of another waviness is); the spread is learnt from how far the
/// segments fall from the prior they were predicted by.
#[derive(Debug, Clone, Copy)]
struct LearntWaviness {
    /// Σ of the closed segments' weights 1/(var + spread₀²) in the drive's waviness, faded
    /// (the starting spread: a spread widened by a move to other roads must not weigh the new
    /// segments less than the old ones).
    weight: f64,
    /// Σ of those weights × the segments' own (data-only) waviness.
    weighted_w: f64,
    /// Σ of the segments, faded (with `weight`, their mean variance).
    count: f64,
    /// Σ of the segments' weights as measurements of the spread, faded.
    spread_weight: f64,
    /// Σ of those weights × the segments' excess squared residual (over what their own and the
    /// drive's uncertainty explain): an estimate of spread² each.
    spread_excess: f64,
    /// Where the last segment ended, m (the fading runs from there).
    x_m: f64,
    /// The spread of w from stretch to stretch, squared (learnt).
    spread2: f64,
    /// The drive's waviness: mean and variance.
    drive_mean: f64,
    drive_var: f64,
}

/// Pseudo-segments the initial spread (`waviness_prior_sd`) counts as: one of perfect
/// reliability. With 4 the spread of a drive on w = 2 roads stayed near 0.11 for the whole
/// drive (its 20 segments weigh about 3, each ±0.1 on its own); with 1 it reaches 0.07–0.08,
/// and the realworld_suite example's median Gd(n0) error on such roads fell 0.082 → 0.073
/// (class centres), 0.085 → 0.076 (in-class), the exact accuracy within ±0.15 everywhere.
const W_SPREAD_PRIOR_SEGMENTS: f64 = 1.0;
/// Bounds of the learnt spread of w from stretch to stretch.
const W_SPREAD_MIN: f64 = 0.02;
const W_SPREAD_MAX: f64 = 0.5;

impl LearntWaviness {
    /// Nothing learnt yet.
    fn new(s: &SpatialClassifierSettings) -> LearntWaviness {
        let mut l = LearntWaviness {
            weight: 0.0,
            weighted_w: 0.0,
            count: 0.0,
            spread_weight: 0.0,
            spread_excess: 0.0,
            x_m: 0.0,
            spread2: s.waviness_prior_sd * s.waviness_prior_sd,
            drive_mean: WAVINESS,
            drive_var: 0.0,
        };
        l.update_drive(s);
        l
    }

    /// Mean and 1/variance of the prior a segment's fit starts from.
    fn prior(&self) -> (f64, f64) {
        (self.drive_mean, 1.0 / (self.spread2 + self.drive_var))
    }

    /// The drive's waviness from the mixture prior and the segments' weighted mean: each
    /// component's posterior, weighted by how well it predicts that mean. The mean's variance
    /// is that of its segments with the learnt spread.
    fn update_drive(&mut self, s: &SpatialClassifierSettings) {
        let spread0 = s.waviness_prior_sd * s.waviness_prior_sd;
        // The segments' mean variance, from Σ 1/(var + spread₀²) and their number.
        let var_mean = (self.count / self.weight.max(f64::MIN_POSITIVE) - spread0).max(0.0);
        let (data_precision, data_mean) = if self.weight > 0.0 {
            (
                self.weight * (var_mean + spread0) / (var_mean + self.spread2),
                self.weighted_w / self.weight,
            )
        } else {
            (0.0, WAVINESS)
        };
        let share = s.waviness_other_share;
        let parts = [
            (1.0 - share, s.waviness_iso_sd),
            (share, s.waviness_other_sd),
        ];
        let mut post = [(0.0, 0.0, 0.0); 2];
        for (j, (share, sd)) in parts.into_iter().enumerate() {
            let v0 = sd * sd;
            let log_evidence = if data_precision > 0.0 {
                let d = data_mean - WAVINESS;
                let marginal = v0 + 1.0 / data_precision;
                -0.5 * (d * d / marginal + marginal.ln())
            } else {
                0.0
            };
            let precision = 1.0 / v0 + data_precision;
            post[j] = (
                if share > 0.0 {
                    share.ln() + log_evidence
                } else {
                    f64::NEG_INFINITY
                },
                (WAVINESS / v0 + data_precision * data_mean) / precision,
                1.0 / precision,
            );
        }
        let top = post[0].0.max(post[1].0);
        let total: f64 = post.iter().map(|p| (p.0 - top).exp()).sum();
        let (mut mean, mut second) = (0.0, 0.0);
        for (log_p, mu, var) in post {
            let p = (log_p - top).exp() / total;
            mean += p * mu;
            second += p * (var + mu * mu);
        }
        self.drive_mean = mean;
        self.drive_var = (second - mean * mean).max(0.0);
    }

    /// Adds a closed segment whose data alone put w at `w` with variance `var`, ending at
    /// `x_m`.
    fn learn(&mut self, s: &SpatialClassifierSettings, w: f64, var: f64, x_m: f64) {
        let fade = (-(x_m - self.x_m).max(0.0) / s.waviness_memory_m).exp();
        self.x_m = self.x_m.max(x_m);
        // The spread, from the segment's residual against the prior it was predicted by:
        // E r² = var + spread² + drive_var. A segment far less certain than the spread says
        // little about it (its weight is its reliability squared).
        let r = w - self.drive_mean;
        let reliability = self.spread2 / (var + self.spread2 + self.drive_var);
        let u = reliability * reliability;
        self.spread_weight = self.spread_weight * fade + u;
        self.spread_excess = self.spread_excess * fade + u * (r * r - var - self.drive_var);
        let spread0 = s.waviness_prior_sd * s.waviness_prior_sd;
        self.spread2 = ((W_SPREAD_PRIOR_SEGMENTS * spread0 + self.spread_excess)
            / (W_SPREAD_PRIOR_SEGMENTS + self.spread_weight))
            .clamp(W_SPREAD_MIN * W_SPREAD_MIN, W_SPREAD_MAX * W_SPREAD_MAX);
        let precision = 1.0 / (var + spread0);
        self.weight = self.weight * fade + precision;
        self.weighted_w = self.weighted_w * fade + precision * w;
        self.count = self.count * fade + 1.0;
        self.update_drive(s);
    }
}

/// Pooled sufficient statistics of a run of blocks: per octave K_b = Σκ and T_b = Σκ E.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Pooled {
    k: [f64; MAX_OCT],
    t: [f64; MAX_OCT],
}

impl Pooled {
    /// `self` − `before`, octave by octave (the pool of the blocks between two running sums).
    fn minus(&self, before: &Pooled) -> Pooled {
        Pooled {
            k: std::array::from_fn(|o| self.k[o] - before.k[o]),
            t: std::array::from_fn(|o| self.t[o] - before.t[o]),
        }
    }
}

/// A segment's running pool along the block ring: the running sum at block i is the pool
/// ([`SpatialClassifier::pool`]) of the chain's blocks `start ..= i` with the segment's start
/// `x0`, so that any pool inside it is the difference of two running sums instead of a sum over
/// up to 200 blocks at every block. A rounding of ≈ 1e-16 of the running sum against the exact
/// sum; the running sums restart with every segment.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Chain {
    /// Absolute index of its first block.
    start: usize,
    /// One past its last block.
    end: usize,
    /// The segment's start, m.
    x0: f64,
    /// False until its running sums are built (a new segment's are built in the first unit
    /// after its change is confirmed).
    ready: bool,
}

impl Chain {
    /// A chain of no blocks yet, from block `start` of a segment starting at `x0`.
    fn empty(start: usize, x0: f64, ready: bool) -> Chain {
        Chain {
            start,
            end: start,
            x0,
            ready,
        }
    }
}

/// The spatial classifier's design for its settings and sample rate: the octave filter bank
/// with its gains over the waviness grid, the block, window and threshold sizes, Welch mode's
/// FFT plan.
///
/// Immutable once built ([`SpatialDesign::new`]); any number of corners share it through an
/// `Arc` ([`SpatialClassifier::from_design`]), each with its own state.
pub struct SpatialDesign {
    settings: SpatialClassifierSettings,
    fs: f64,
    dx: f64,
    octaves: [Octave; MAX_OCT],
    n_oct: usize,
    grid_per_block: usize,
    lookahead: usize,
    /// Decided segments kept (see [`SEGMENT_HISTORY`]).
    segment_history: usize,
    /// Events that may wait for their sample: one per block over the look-ahead's reach.
    event_queue: usize,
    /// Levels kept for `centred_level` (0 = off): one per block over the look-ahead's reach at
    /// the fastest speed read.
    snapshot_len: usize,
    max_avg_blocks: usize,
    /// Longest extended average, blocks (`max_avg_blocks` when the average is not extended).
    ext_avg_blocks: usize,
    w_blocks: usize,
    hist_blocks: usize,
    /// Blocks of one chunk of the dispersion (0 = no dispersion learnt).
    dispersion_chunk_blocks: usize,
    /// Fading of the dispersion's sums per committed chunk pair.
    dispersion_fade: f64,
    /// Blocks after a split whose octave o the change test leaves out (its filter's ringing).
    change_skip: [usize; MAX_OCT],
    min_avg_blocks: usize,
    /// Most blocks of a held run outlying in the short-event octaves.
    held_max: usize,
    /// Most blocks of a held run in all (at least `held_max`).
    hump_held_max: usize,
    /// Octaves of the short-event test.
    event_mask: u8,
    /// Octaves of the hump test (0 = none).
    hump_mask: u8,
    /// χ² threshold by number of candidate splits (index = count).
    thresholds: Vec<f64>,
    /// The provisional changes' χ² threshold by number of candidate splits (empty = none).
    provisional_thresholds: Vec<f64>,
    /// Factor over the segment's level that makes a block an outlier.
    event_factor: f64,
    /// Factor over the segment's level below which a block ends a held run (√event_factor).
    event_end_factor: f64,
    /// Blocks kept in the ring.
    ring_blocks: usize,
    /// Grid heights kept for an event's size.
    zring_len: usize,
    welch: Option<WelchDesign>,
    /// The road observer's power share per octave over speed, divided out of the block
    /// energies (None: taken as 1, e.g. for an observer that does not say).
    observer_pass: Option<ObserverPass>,
}

/// Speeds of the [`ObserverPass`] table: log-spaced over [`OBSERVER_PASS_V`], m/s.
const OBSERVER_PASS_POINTS: usize = 32;
const OBSERVER_PASS_V: (f64, f64) = (0.5, 80.0);

/// The share of each octave's road power the road observer passes into its estimate, over
/// speed (from [`SpatialDesign::with_observer_pass`]).
#[derive(Debug, Clone, PartialEq)]
struct ObserverPass {
    speeds: LogGrid,
    /// Per speed point, per octave.
    share: Vec<[f64; MAX_OCT]>,
    /// Per speed point, per octave: the mean square the sensors' noise puts into the octave's
    /// statistic, divided by the share as a block's energy is (block-energy units).
    noise: Vec<[f64; MAX_OCT]>,
}

impl ObserverPass {
    /// Every octave's (share, noise energy) at speed `v`: linear in log speed between the
    /// table's points, the end points beyond them. One speed lookup (a logarithm) for all.
    fn at(&self, v: f64) -> [(f64, f64); MAX_OCT] {
        let (i, f) = self.speeds.locate(v);
        let blend = |t: &[[f64; MAX_OCT]], o: usize| t[i][o] * (1.0 - f) + t[i + 1][o] * f;
        std::array::from_fn(|o| (blend(&self.share, o), blend(&self.noise, o)))
    }
}

/// Points in log n of the noise energy's integral over the band (shared by the octaves).
const NOISE_POINTS: usize = 48;

/// The spatial roughness classifier of one corner (implements [`RoughnessClassifier`]): a
/// shared [`SpatialDesign`] and this corner's state.
#[derive(Clone)]
pub struct SpatialClassifier {
    design: Arc<SpatialDesign>,
    // --- this corner's state ---
    /// The last decision's segment-dependent part, keyed by the segment's (level bits,
    /// waviness index, lowest and highest octave): it changes once per block at most, and
    /// costs a logarithm and three powers per sample otherwise.
    decision_cache: Option<((u64, usize, usize, usize), SegmentDecision)>,
    /// Block work spread over the samples after the block.
    block_work: BlockWork,
    /// Prefix sums of the change test (see [`ChangePrefix`]), one more than `hist_blocks`.
    change_prefix: Vec<ChangePrefix>,
    /// The waviness prior learnt from the closed segments.
    learnt_w: LearntWaviness,
    /// The learnt dispersion of the level (see `dispersion_memory_m`).
    dispersion: Dispersion,
    x_m: f64,
    /// Last four (distance, height) samples for the interpolation, oldest first.
    hist: [(f64, f64); 4],
    n_hist: usize,
    next_grid_x: f64,
    prev_grid_z: Option<f64>,
    filt: [[[f64; 2]; 3]; MAX_OCT],
    block_sum: [f64; MAX_OCT],
    block_count: usize,
    block_x_start: f64,
    block_v_min: f64,
    block_v_max: f64,
    taint_until_x: f64,
    block_tainted: bool,
    /// Per octave: blocks starting before this distance are not used (filter settling).
    valid_from_x: [f64; MAX_OCT],
    /// Distance from which a hump may start: not in the ringing of the road estimate after an
    /// event (the observer's own body-mode error after a pothole reads as a hump at walking
    /// pace).
    hump_from_x: f64,
    blocks: Vec<Block>,
    /// Running pool sums, one per slot of `blocks` (see [`Chain`]).
    running: Vec<Pooled>,
    /// The current segment's chain and the one before it (the old segment of a change).
    chains: [Chain; 2],
    /// Absolute index and running sum of the block that last left the ring (`usize::MAX`
    /// before any did): the sum before the ring's oldest block.
    dropped: (usize, Pooled),
    blocks_head: usize,
    blocks_len: usize,
    seg_start: usize,
    /// Absolute index of the next block.
    n_blocks: usize,
    /// Decided stretches, newest first: every sample still in the look-ahead needs the one it
    /// lies on.
    segments: Vec<Segment>,
    /// A level shift the change test sees above the provisional threshold but not above the
    /// change threshold: decides the samples from its split on while it lasts (see
    /// `provisional_false_alarms_per_km`).
    provisional: Option<Segment>,
    /// Blocks held back as a possible short event.
    held: [Block; MAX_HELD],
    held_len: usize,
    /// Whether the held run started in the hump octaves alone.
    held_hump: bool,
    /// Sum of the held blocks' levels in the event octaves over the segment's.
    held_top_sum: f64,
    /// The same in the hump octaves.
    held_hump_sum: f64,
    /// Recent grid heights (distance, height) for the event's size, oldest first: always
    /// full, the oldest dropped as a new one comes (NaN distances before any came).
    zring: VecDeque<(f64, f64)>,
    /// Events found but not yet attached to a decided sample, oldest first.
    events: Vec<RoadEvent>,
    events_len: usize,
    welch: Option<WelchState>,
    /// The current segment's levels as they were decided, with the distance the newest block
    /// reached then, oldest first (a ring; empty unless `centred_level` is set).
    snapshots: VecDeque<(f64, Segment)>,
    /// (x, v) of the inputs not yet decided, oldest first: at most the look-ahead's, room for
    /// which is allocated once.
    pending: VecDeque<(f64, f64)>,
    t_prev: Option<f64>,
}

/// Per speed of `speeds` and octave of `design`: the mean square the estimate's noise (one-sided
/// temporal density `noise_psd(f, v)`) puts into the octave's statistic, ∫ v S(n v) |K|² |D H|² dn
/// over the ISO band (K the interpolation onto the grid), divided by the octave's `share` and
/// interpolation pass at that speed as a block's energy is. The noise is flatter than a road,
/// so the interpolation takes more of it than of the road near an octave's top: dividing by
/// the road's pass alone would over-state it at speed.
fn noise_table(
    design: &SpatialDesign,
    speeds: &LogGrid,
    share: &[[f64; MAX_OCT]],
    noise_psd: &dyn Fn(f64, f64) -> f64,
) -> Vec<[f64; MAX_OCT]> {
    let (a, b) = DEFAULT_BAND_CYCLES_PER_M;
    let step = (b / a).ln() / NOISE_POINTS as f64;
    let interp_power = catmull_rom_power_table();
    let fs = design.fs;
    (0..speeds.len())
        .map(|i| {
            let v = speeds.point(i);
            let mut energy = [0.0; MAX_OCT];
            for j in 0..NOISE_POINTS {
                let n = a * (step * (j as f64 + 0.5)).exp();
                // Spatial density v·S(n v), times dn = n d(ln n).
                let density = v
                    * noise_psd(n * v, v)
                    * interpolated_power(&interp_power, n * v / fs)
                    * n
                    * step;
                if !(density.is_finite() && density > 0.0) {
                    continue;
                }
                for (o, e) in energy.iter_mut().enumerate().take(design.n_oct) {
                    let (d2, h2) = slope_filter_power(&design.octaves[o].sections, n, design.dx);
                    *e += density * d2 * h2;
                }
            }
            std::array::from_fn(|o| {
                if o < design.n_oct {
                    energy[o] / share[i][o] / design.octaves[o].interp_pass_at(v, fs)
                } else {
                    0.0
                }
            })
        })
        .collect()
}

impl SpatialDesign {
    /// [`SpatialDesign::new`] for a road estimate that passes `share(lo, hi, v)` of a w = 2
    /// road's power between `lo` and `hi` cycles/m at speed `v` (e.g.
    /// `KalmanDesign::road_power_share`): tabulated once per octave over speed and divided out
    /// of each block's energies at its speed, as the interpolation's loss is. Shares outside
    /// [0.3, 1.5] are taken as the bound (an octave the observer loses that badly is not one to
    /// read anyway).
    ///
    /// `noise_psd(f, v)` is the one-sided temporal density, m²/Hz, of the estimate's error
    /// from the sensors' noise at `f` Hz and speed `v` (e.g. `KalmanDesign::noise_psd`): each
    /// octave's noise energy over speed is tabulated from it, subtracted from the blocks'
    /// energies and compared with the road's (`max_noise_ratio`).
    pub fn with_observer_pass(
        settings: &SpatialClassifierSettings,
        sample_rate_hz: f64,
        share: &dyn Fn(f64, f64, f64) -> f64,
        noise_psd: &dyn Fn(f64, f64) -> f64,
    ) -> Result<Self> {
        let mut design = SpatialDesign::new(settings, sample_rate_hz)?;
        let (v0, v1) = OBSERVER_PASS_V;
        let speeds = LogGrid::new(v0, v1, OBSERVER_PASS_POINTS);
        let octaves = &design.octaves;
        let n_oct = design.n_oct;
        let table: Vec<[f64; MAX_OCT]> = (0..speeds.len())
            .map(|i| {
                let v = speeds.point(i);
                std::array::from_fn(|o| {
                    if o >= n_oct {
                        return 1.0;
                    }
                    let r = share(octaves[o].lo, octaves[o].hi, v);
                    if r.is_finite() {
                        r.clamp(0.3, 1.5)
                    } else {
                        1.0
                    }
                })
            })
            .collect();
        let noise = noise_table(&design, &speeds, &table, noise_psd);
        design.observer_pass = Some(ObserverPass {
            speeds,
            share: table,
            noise,
        });
        Ok(design)
    }

    /// Per octave at speed `v`: the share of the road power the observer passes (1 without a
    /// table) and the noise energy in block-energy units (0 without one).
    fn observer_at(&self, v: f64) -> [(f64, f64); MAX_OCT] {
        self.observer_pass
            .as_ref()
            .map_or([(1.0, 0.0); MAX_OCT], |p| p.at(v))
    }

    /// Designs the classifier for samples at `sample_rate_hz`.
    pub fn new(settings: &SpatialClassifierSettings, sample_rate_hz: f64) -> Result<Self> {
        settings.validate()?;
        check_range("sample_rate_hz", sample_rate_hz, 1.0, 1e6, "1 .. 1e6 Hz")?;
        let s = settings.clone();
        let dx = s.grid_spacing_m;
        let (lo, hi) = s.band_cycles_per_m;
        // Contiguous octaves from the top down; the last one may be narrower to end at lo.
        let n_oct = ((hi / lo).log2() - 1e-9).ceil().clamp(1.0, MAX_OCT as f64) as usize;
        let interp_power = catmull_rom_power_table();
        let distinct: Vec<Octave> = (0..n_oct)
            .map(|k| {
                let top = hi / 2f64.powi(k as i32);
                Octave::new((top / 2.0).max(lo), top, dx, &interp_power)
            })
            .collect();
        // The slots past the bank hold copies of its last octave (never read as octaves).
        let mut octaves: [Octave; MAX_OCT] =
            std::array::from_fn(|i| distinct[i.min(n_oct - 1)].clone());
        // Neighbouring octaves' skirts overlap, so their energies are correlated and Σκ_b
        // overstates the information; scale every κ so the combined level has its true shape.
        let rho = overlap_factor(&octaves[..n_oct], dx);
        for o in &mut octaves {
            o.kappa_per_m *= rho;
        }
        let grid_per_block = ((s.block_m / dx).round() as usize).max(1);
        let hist_blocks = match s.mode {
            SpatialMode::SlopeEnergy => (s.history_m / s.block_m).ceil() as usize,
            SpatialMode::Welch => (2.0 * s.welch_window_m / s.welch_segment_m).ceil() as usize + 1,
        }
        .max(2);
        let w_blocks = ((s.waviness_window_m / s.block_m).round() as usize).max(1);
        let change_skip: [usize; MAX_OCT] = std::array::from_fn(|o| {
            if o < n_oct {
                ((CHANGE_RING_WAVELENGTHS / octaves[o].lo / s.block_m + 1e-9).floor() as usize)
                    .min(hist_blocks)
            } else {
                0
            }
        });
        let chi2_table = |per_km: f64| -> Vec<f64> {
            let alpha_block = (per_km * s.block_m / 1000.0).min(0.5);
            (0..=hist_blocks)
                .map(|n| {
                    let a = alpha_block / n.max(1) as f64;
                    normal_quantile(a / 2.0).powi(2)
                })
                .collect()
        };
        let thresholds = chi2_table(s.false_alarms_per_km);
        let provisional_thresholds = if s.provisional_false_alarms_per_km > 0.0 {
            chi2_table(s.provisional_false_alarms_per_km)
        } else {
            Vec::new()
        };
        let alpha_event = (s.event_false_per_km * s.block_m / 1000.0).min(0.5);
        let welch = match s.mode {
            SpatialMode::SlopeEnergy => None,
            SpatialMode::Welch => {
                let n = ((s.welch_segment_m / dx).round() as usize).max(16);
                let fft = FftPlanner::new().plan_fft_forward(n);
                let window: Vec<f64> = (0..n)
                    .map(|i| 0.5 - 0.5 * (std::f64::consts::TAU * i as f64 / n as f64).cos())
                    .collect();
                let window_power = window.iter().map(|w| w * w).sum();
                Some(WelchDesign {
                    fft,
                    window,
                    window_power,
                    hop: (n / 2).max(1),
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
        let max_avg_blocks = ((avg_m / unit_m).round() as usize).max(1);
        let ext_avg_blocks = match s.mode {
            SpatialMode::SlopeEnergy => (s.extended_average_m / unit_m).round() as usize,
            SpatialMode::Welch => 0,
        }
        .max(max_avg_blocks);
        let ring_blocks = hist_blocks
            .max(w_blocks)
            .max(max_avg_blocks)
            .max(ext_avg_blocks);
        let held_max = ((s.event_max_m / s.block_m).floor() as usize).min(MAX_HELD);
        let hump_held_max = ((s.hump_max_m / s.block_m).floor() as usize)
            .min(MAX_HELD)
            .max(held_max);
        // Octaves whose bottom lies in [from, below) cycles/m.
        let octaves_from = |from: f64, below: f64| {
            let mut mask = 0u8;
            for (o, oct) in octaves.iter().enumerate().take(n_oct) {
                if oct.lo >= from * (1.0 - 1e-9) && oct.lo < below * (1.0 - 1e-9) {
                    mask |= 1 << o;
                }
            }
            mask
        };
        let event_mask = octaves_from(s.event_band_lo_cycles_per_m, f64::INFINITY);
        let hump_mask = if s.hump_max_m > 0.0 {
            octaves_from(s.hump_band_lo_cycles_per_m, s.event_band_lo_cycles_per_m)
        } else {
            0
        };
        // Heights kept for an event's size: the held run plus a block and a metre each side.
        let longest_run_m = s.event_max_m.max(s.hump_max_m);
        let zring_len = (((longest_run_m + 2.0 * s.block_m + 2.0) / dx).ceil() as usize).max(4);
        let lookahead = (s.lookahead_s * sample_rate_hz).round() as usize;
        // Blocks the look-ahead reaches at the fastest speed its queues are sized for.
        let reach_blocks =
            (s.lookahead_s * LOOKAHEAD_MAX_SPEED_MPS / (s.block_m * s.road_scale)).ceil() as usize;
        let snapshot_len = if s.centred_level {
            reach_blocks.clamp(2, MAX_SNAPSHOTS)
        } else {
            0
        };
        Ok(SpatialDesign {
            fs: sample_rate_hz,
            dx,
            octaves,
            n_oct,
            grid_per_block,
            lookahead,
            segment_history: SEGMENT_HISTORY
                * ((s.lookahead_s / SEGMENT_HISTORY_S).ceil() as usize).max(1),
            event_queue: reach_blocks + 4,
            snapshot_len,
            max_avg_blocks,
            ext_avg_blocks,
            w_blocks,
            hist_blocks,
            dispersion_chunk_blocks: if s.mode == SpatialMode::SlopeEnergy
                && s.dispersion_memory_m > 0.0
            {
                ((DISPERSION_CHUNK_M / s.block_m).round() as usize).max(2)
            } else {
                0
            },
            dispersion_fade: (-DISPERSION_CHUNK_M / s.dispersion_memory_m).exp(),
            change_skip,
            min_avg_blocks: ((min_m / unit_m).ceil() as usize).max(1),
            held_max,
            hump_held_max,
            event_mask,
            hump_mask,
            thresholds,
            provisional_thresholds,
            // The heaviest tail a block's energy can have is one complex degree of freedom (an
            // exponential, P(E > q·mean) = e^-q): a Gamma tail at the blocks' mean shape κ
            // would flag the band-pass road's own peaks several times per km.
            event_factor: -alpha_event.ln(),
            // Hysteresis: a held run goes on while its blocks are nearer (in log) to the outlier
            // level than to the segment's. Ending it at the first block under the outlier level
            // cut the first metres of a rougher road into false events (one-block energies
            // are about exponential, so a road 16 times rougher has a block under 7.6 times
            // the old level every few metres): each false event threw its blocks away and
            // restarted every octave's settling, delaying the change by up to 30 m.
            event_end_factor: (-alpha_event.ln()).sqrt(),
            settings: s,
            ring_blocks,
            zring_len,
            welch,
            observer_pass: None,
        })
    }

    /// Octave `i` of the bank: (lo, hi, gain C at w = 2, Gamma shape per metre), for
    /// tests/plots; `None` past the last octave.
    pub fn band_constants(&self, i: usize) -> Option<(f64, f64, f64, f64)> {
        if i >= self.n_oct {
            return None;
        }
        let o = &self.octaves[i];
        Some((o.lo, o.hi, o.ln_gain[w2_index()].exp(), o.kappa_per_m))
    }

    /// Gain C_b(w) of octave `i` at waviness `w` (nearest grid point), for tests.
    pub fn octave_gain(&self, i: usize, w: f64) -> Option<f64> {
        let o = self.octaves.get(i).filter(|_| i < self.n_oct)?;
        Some(o.ln_gain[w_index(w)].exp())
    }

    /// Look-ahead, samples.
    pub fn lag_samples(&self) -> usize {
        self.lookahead
    }
}

impl SpatialClassifier {
    /// Designs the classifier and starts one corner on it ([`SpatialDesign::new`], then
    /// [`SpatialClassifier::from_design`]).
    pub fn new(settings: &SpatialClassifierSettings, sample_rate_hz: f64) -> Result<Self> {
        let design = SpatialDesign::new(settings, sample_rate_hz)?;
        Ok(SpatialClassifier::from_design(Arc::new(design)))
    }

    /// One corner on `design`, its state fresh; allocates its buffers here only.
    pub fn from_design(design: Arc<SpatialDesign>) -> Self {
        let d = &*design;
        SpatialClassifier {
            x_m: 0.0,
            hist: [(0.0, 0.0); 4],
            n_hist: 0,
            next_grid_x: 0.0,
            prev_grid_z: None,
            filt: [[[0.0; 2]; 3]; MAX_OCT],
            block_sum: [0.0; MAX_OCT],
            block_count: 0,
            block_x_start: 0.0,
            block_v_min: f64::INFINITY,
            block_v_max: 0.0,
            taint_until_x: 0.0,
            block_tainted: false,
            valid_from_x: [0.0; MAX_OCT],
            hump_from_x: 0.0,
            blocks: vec![Block::default(); d.ring_blocks],
            running: vec![Pooled::default(); d.ring_blocks],
            chains: [Chain::empty(0, 0.0, true), Chain::empty(0, 0.0, false)],
            dropped: (usize::MAX, Pooled::default()),
            blocks_head: 0,
            blocks_len: 0,
            seg_start: 0,
            n_blocks: 0,
            segments: vec![Segment::default(); d.segment_history],
            provisional: None,
            held: [Block::default(); MAX_HELD],
            held_len: 0,
            held_hump: false,
            held_top_sum: 0.0,
            held_hump_sum: 0.0,
            zring: std::iter::repeat_n((f64::NAN, 0.0), d.zring_len).collect(),
            events: vec![RoadEvent::default(); d.event_queue],
            events_len: 0,
            welch: d.welch.as_ref().map(WelchState::new),
            snapshots: VecDeque::with_capacity(d.snapshot_len),
            pending: VecDeque::with_capacity(d.lookahead + 1),
            t_prev: None,
            decision_cache: None,
            block_work: BlockWork::default(),
            change_prefix: vec![ChangePrefix::default(); d.hist_blocks + 1],
            learnt_w: LearntWaviness::new(&d.settings),
            dispersion: Dispersion::new(),
            design,
        }
    }

    /// The design this corner runs on (shared with the other corners built from it).
    pub fn design(&self) -> &Arc<SpatialDesign> {
        &self.design
    }

    /// Latest Gd(n0) estimate of the current segment, m³ (0 if none yet), at full road scale.
    pub fn current_gd_n0_m3(&self) -> f64 {
        self.full_scale_gd(&self.segments[0])
    }

    /// The learnt dispersion of the road's level about its segments' (1 = Gamma energies of a
    /// stationary road; see `dispersion_memory_m`).
    pub fn current_dispersion(&self) -> f64 {
        self.dispersion.phi
    }

    /// Latest waviness estimate of the current segment (0 if none yet).
    pub fn current_waviness(&self) -> f64 {
        if self.segments[0].gd > 0.0 {
            w_of(self.segments[0].wi)
        } else {
            0.0
        }
    }

    /// The level and waviness index an octave's noise is compared with: the current segment's,
    /// or before there is one a class-A road's (the smoothest class's geometric mean at this
    /// road scale, w = 2).
    fn noise_reference(&self) -> (f64, usize) {
        let seg = &self.segments[0];
        if seg.gd > 0.0 {
            (seg.gd, seg.wi)
        } else {
            (
                IsoClass::A.gd_geometric_mean_m3() * self.design.settings.road_scale,
                w2_index(),
            )
        }
    }

    /// Gd(n0) of a segment at full road scale: a scale model's heights and lengths both scale by
    /// s, so its fitted level is s^(3−w) times the full-size one.
    fn full_scale_gd(&self, seg: &Segment) -> f64 {
        let s = self.design.settings.road_scale;
        if s == 1.0 {
            return seg.gd;
        }
        seg.gd / s.powf(3.0 - w_of(seg.wi))
    }

    /// Block `i` of the ring, 0 = oldest kept.
    fn block(&self, i: usize) -> &Block {
        &self.blocks[self.slot(i)]
    }

    /// Ring slot of the `i`-th oldest block (of `blocks` and `running`).
    fn slot(&self, i: usize) -> usize {
        let cap = self.blocks.len();
        (self.blocks_head + cap - self.blocks_len + i) % cap
    }

    /// The blocks with absolute indices [from, to) still in the ring, oldest first (the ring
    /// as its two contiguous runs: no index arithmetic per block).
    fn blocks_between(&self, from: usize, to: usize) -> impl Iterator<Item = &Block> {
        let oldest_abs = self.oldest_abs();
        let from = from.max(oldest_abs);
        let n = to.max(from) - from;
        let cap = self.blocks.len();
        let start = if cap == 0 {
            0
        } else {
            (self.blocks_head + cap - self.blocks_len + (from - oldest_abs)) % cap
        };
        let first = (cap - start).min(n);
        self.blocks[start..start + first]
            .iter()
            .chain(&self.blocks[..n - first])
    }

    fn oldest_abs(&self) -> usize {
        self.n_blocks - self.blocks_len
    }

    /// Queues a finished block for the fits (see [`SpatialClassifier::work`]).
    fn push_block(&mut self, b: Block) {
        if self.block_work.to_push.len() >= TO_PUSH_CAP {
            self.work_all();
        }
        self.block_work.to_push.push_back(b);
    }

    /// Queues what `finish_block` produced for the event test (see [`SpatialClassifier::work`]).
    fn queue_screen(&mut self, item: Screen) {
        if self.block_work.incoming.len() >= INCOMING_CAP {
            self.work_all();
        }
        self.block_work.incoming.push_back(item);
    }

    /// Does the queued block work, one heavy unit (a change test or a fit) per call unless
    /// blocks queue up faster than that: the work of a block is spread over the samples after
    /// it, so that no step costs a whole block's (issue 11's bound on the worst step). Order is
    /// kept: every block is screened, stored, tested for a change and fitted before the next.
    fn work(&mut self) {
        let mut heavy = 0;
        loop {
            match self.block_work.phase {
                Phase::Detect => {
                    self.block_work.phase = Phase::Pool(Fit::Current);
                    if self.design.settings.mode == SpatialMode::SlopeEnergy
                        && self.change_test_begin()
                    {
                        // The splits a chunk per unit from the next one on: this unit comes
                        // in the step that closed the block.
                        self.block_work.phase = Phase::DetectRest;
                    }
                }
                Phase::DetectRest => {
                    let sc = &self.block_work.scan;
                    if sc.next_j < sc.n {
                        self.change_test_scan(sc.next_j + SCAN_CHUNK);
                    }
                    if self.block_work.scan.next_j >= self.block_work.scan.n {
                        let changed = self.change_test_decide();
                        self.block_work.phase =
                            Phase::Pool(if changed { Fit::Old } else { Fit::Current });
                    }
                }
                Phase::Pool(fit) => {
                    if fit == Fit::Old {
                        self.build_chain();
                    }
                    let (start, end, x0) = self.fit_range(fit);
                    // The waviness window (up to 200 blocks) in two units: two differences of
                    // running sums, or, where no chain holds it, sums over its blocks (the
                    // worst unit).
                    let from = self.waviness_window_start(start, end);
                    let mid = from + (end - from) / 2;
                    self.block_work.pooled = self.pool(from, mid, x0);
                    self.block_work.pool_rest = (mid, end, x0);
                    self.block_work.phase = Phase::PoolRest(fit);
                }
                Phase::PoolRest(fit) => {
                    let (from, to, x0) = self.block_work.pool_rest;
                    let rest = self.pool(from, to, x0);
                    let p = &mut self.block_work.pooled;
                    for o in 0..MAX_OCT {
                        p.k[o] += rest.k[o];
                        p.t[o] += rest.t[o];
                    }
                    self.block_work.phase = Phase::Waviness(fit);
                }
                Phase::Waviness(fit) => {
                    // The segment's index at the previous block (the old one is segments[1]).
                    let near = match fit {
                        Fit::Current => self.segments[0].wi,
                        Fit::Old => self.segments[1].wi,
                    };
                    self.block_work.wi = self.waviness_of(&self.block_work.pooled, near);
                    self.block_work.phase = Phase::Level(fit);
                    // The climb takes a few evaluations (≈ 130 ns): the level shares its unit.
                    continue;
                }
                Phase::Level(Fit::Old) => {
                    let (start, end, x0) = self.block_work.old;
                    let old = self.fit_level(start, end, x0, self.block_work.wi);
                    // A segment too short for any settled octave keeps its interim level.
                    if old.gd > 0.0 || !self.segments[1].interim {
                        self.segments[1] = Segment {
                            x_start: self.segments[1].x_start,
                            ..old
                        };
                    }
                    self.block_work.phase = Phase::Learn;
                }
                Phase::Learn => {
                    // Still the old segment's statistics: the current fit pools next.
                    let pooled = self.block_work.pooled;
                    self.learn_waviness(&pooled, self.block_work.wi, self.segments[0].x_start);
                    self.block_work.phase = Phase::Pool(Fit::Current);
                }
                Phase::Level(Fit::Current) => {
                    self.update_current(self.block_work.wi);
                    self.block_work.phase = Phase::Idle;
                }
                Phase::Idle => {
                    if let Some(b) = self.block_work.to_push.pop_front() {
                        self.store_block(b);
                        self.block_work.phase = Phase::Detect;
                        continue;
                    }
                    if let Some(item) = self.block_work.incoming.pop_front() {
                        match item {
                            Screen::Block(b) => self.screen_block(b),
                            Screen::Gap => self.clear_held(),
                        }
                        continue;
                    }
                    return;
                }
            }
            heavy += 1;
            if heavy >= 1 && self.block_work.incoming.len() <= WORK_SLACK {
                return;
            }
        }
    }

    /// The blocks [start, end) and start distance of the segment `fit` is about.
    fn fit_range(&self, fit: Fit) -> (usize, usize, f64) {
        match fit {
            Fit::Old => self.block_work.old,
            Fit::Current => (self.seg_start, self.n_blocks, self.segments[0].x_start),
        }
    }

    /// All queued block work, now (the end of the drive, or a full queue).
    fn work_all(&mut self) {
        while self.block_work.phase != Phase::Idle
            || !self.block_work.to_push.is_empty()
            || !self.block_work.incoming.is_empty()
        {
            self.work();
        }
    }

    /// Stores a block in the ring (the segment start moves with the ring's oldest block).
    fn store_block(&mut self, mut b: Block) {
        for (o, oct) in self.design.octaves[..self.design.n_oct].iter().enumerate() {
            if b.mask & (1 << o) != 0 {
                b.k[o] = oct.shape(b.len_m);
                b.ke[o] = b.k[o] * b.e[o];
            }
        }
        let cap = self.blocks.len();
        let slot = self.blocks_head;
        if self.blocks_len == cap {
            self.dropped = (self.oldest_abs(), self.running[slot]);
        }
        let abs = self.n_blocks;
        let chain = self.chains[0];
        // Extends the current chain (a chain not yet built is built whole, later).
        let running = if chain.ready && chain.end == abs {
            let before = if abs == chain.start {
                Some(Pooled::default())
            } else {
                self.running_at(abs - 1)
            };
            before.map(|before| self.add_block(before, &b, chain.x0))
        } else {
            None
        };
        self.blocks[slot] = b;
        self.blocks_head = (self.blocks_head + 1) % cap;
        if self.blocks_len < cap {
            self.blocks_len += 1;
        }
        self.n_blocks += 1;
        match running {
            Some(r) => {
                self.running[slot] = r;
                self.chains[0].end = abs + 1;
            }
            None => self.chains[0].ready = false,
        }
        let oldest_abs = self.oldest_abs();
        if self.seg_start < oldest_abs {
            self.seg_start = oldest_abs;
        }
        let chunk = self.design.dispersion_chunk_blocks;
        if chunk > 0 {
            let wi = self.segments[0].wi;
            let (mut k, mut y) = (0.0, 0.0);
            for (o, oct) in self.design.octaves[..self.design.n_oct].iter().enumerate() {
                if b.mask & (1 << o) != 0 {
                    k += b.k[o];
                    y += b.ke[o] * oct.inv_gain[wi];
                }
            }
            let d = &mut self.dispersion;
            d.add_block(abs, k, y, chunk);
            d.commit(
                self.n_blocks,
                self.design.hist_blocks,
                self.design.dispersion_fade,
            );
        }
    }

    /// Level and Gamma shape of one block at waviness index `wi`, from the octaves in `mask`
    /// (Welch mode: the block's own estimate).
    fn block_level(&self, b: &Block, wi: usize, mask: u8) -> (f64, f64) {
        if self.design.settings.mode == SpatialMode::Welch {
            return (b.gd, b.kappa);
        }
        let (mut k, mut ky) = (0.0, 0.0);
        for (o, oct) in self.design.octaves[..self.design.n_oct].iter().enumerate() {
            if b.mask & mask & (1 << o) != 0 {
                let kb = oct.shape(b.len_m);
                k += kb;
                ky += kb * b.e[o] * oct.inv_gain[wi];
            }
        }
        (if k > 0.0 { ky / k } else { 0.0 }, k)
    }

    /// Sufficient statistics of blocks with absolute indices [from, to); octave b only from
    /// `x0 + settle_b` on (its filter's memory of the road before `x0`).
    fn pool(&self, from: usize, to: usize, x0: f64) -> Pooled {
        if let Some(p) = self.chain_pool(from, to, x0) {
            return p;
        }
        self.pool_summed(from, to, x0)
    }

    /// [`SpatialClassifier::pool`] from the running sums of a chain that holds every block of
    /// it with the same `x0`; `None` where no chain does.
    fn chain_pool(&self, from: usize, to: usize, x0: f64) -> Option<Pooled> {
        let from = from.max(self.oldest_abs());
        if to <= from {
            return Some(Pooled::default());
        }
        let c = self.chains.iter().find(|c| {
            c.ready && c.x0.to_bits() == x0.to_bits() && from >= c.start && to <= c.end
        })?;
        let last = self.running_at(to - 1)?;
        if from == c.start {
            return Some(last);
        }
        Some(last.minus(&self.running_at(from - 1)?))
    }

    /// The running sum of block `abs` (in the ring, or the one that left it last).
    fn running_at(&self, abs: usize) -> Option<Pooled> {
        let oldest = self.oldest_abs();
        if abs >= oldest && abs < self.n_blocks {
            Some(self.running[self.slot(abs - oldest)])
        } else if abs == self.dropped.0 {
            Some(self.dropped.1)
        } else {
            None
        }
    }

    /// `before` with block `b` of a segment starting at `x0` added: each octave once its filter
    /// has settled after `x0`. An octave outside the block's mask adds shape 0, so the sums (from
    /// +0, of terms ≥ 0) are those of skipping it, bit for bit.
    fn add_block(&self, mut before: Pooled, b: &Block, x0: f64) -> Pooled {
        for (o, oct) in self.design.octaves[..self.design.n_oct].iter().enumerate() {
            if b.x_start >= x0 + oct.settle_m {
                before.k[o] += b.k[o];
                before.t[o] += b.ke[o];
            }
        }
        before
    }

    /// Builds the current chain's running sums over its blocks so far (after a change: the
    /// blocks from the split on, at most the change test's history).
    fn build_chain(&mut self) {
        let mut chain = self.chains[0];
        if chain.ready {
            return;
        }
        let start = chain.start.max(self.oldest_abs());
        if start != chain.start {
            // Its first blocks have left the ring: no sums for it (pools are summed).
            return;
        }
        let mut acc = Pooled::default();
        for abs in start..self.n_blocks {
            let slot = self.slot(abs - self.oldest_abs());
            acc = self.add_block(acc, &self.blocks[slot], chain.x0);
            self.running[slot] = acc;
        }
        chain.end = self.n_blocks;
        chain.ready = true;
        self.chains[0] = chain;
    }

    /// [`SpatialClassifier::pool`] summed block by block.
    fn pool_summed(&self, from: usize, to: usize, x0: f64) -> Pooled {
        self.blocks_between(from, to)
            .fold(Pooled::default(), |p, b| self.add_block(p, b, x0))
    }

    /// Level Ĝ(w) = Σ T_b/C_b(w) / Σ K_b given the waviness index (0 when nothing pooled), with
    /// the lowest and highest octave that contributed.
    fn level(&self, p: &Pooled, wi: usize) -> (f64, usize, usize) {
        let (mut k, mut t) = (0.0, 0.0);
        let (mut lo, mut hi) = (0, usize::MAX);
        for o in 0..self.design.n_oct {
            if p.k[o] > 0.0 {
                k += p.k[o];
                t += p.t[o] * self.design.octaves[o].inv_gain[wi];
                lo = o;
                if hi == usize::MAX {
                    hi = o;
                }
            }
        }
        if k > 0.0 {
            (t / k, lo, hi)
        } else {
            (0.0, 0, 0)
        }
    }

    /// Maximum a-posteriori waviness index of pooled statistics: the profile Gamma
    /// log-likelihood ℓ(w) = −K ln Ĝ(w) − Σ K_b ln C_b(w) plus the prior around w = 2. The
    /// search starts from `near`, the index the same segment had at the previous block.
    fn fit_waviness(&self, p: &Pooled, near: usize) -> usize {
        let sd = self.design.settings.waviness_prior_sd;
        let i2 = w2_index();
        let Some(k) = self.waviness_evidence(p) else {
            return i2;
        };
        if sd <= 0.0 {
            return i2;
        }
        let (mean, inv_var) = self.learnt_w.prior();
        let log_posterior = |wi: usize| {
            let dw = w_of(wi) - mean;
            self.waviness_log_likelihood(p, k, wi) - 0.5 * dw * dw * inv_var
        };
        // The posterior is close to concave in w (each octave's ln C_b is nearly linear in w):
        // uphill from the previous block's index, which one block moves by a step or two, finds
        // the grid maximum in a few evaluations (a logarithm each). Where the start is not
        // finite, coarse to fine: every W_COARSE-th grid value, then the best's neighbours.
        let near = near.min(N_W - 1);
        let mut at = log_posterior(near);
        if at > f64::NEG_INFINITY {
            let mut i = near;
            let up = |i: usize| (i + 1 < N_W).then(|| log_posterior(i + 1));
            let down = |i: usize| (i > 0).then(|| log_posterior(i - 1));
            match (up(i), down(i)) {
                (Some(u), _) if u > at => {
                    (i, at) = (i + 1, u);
                    while let Some(u) = up(i).filter(|&u| u > at) {
                        (i, at) = (i + 1, u);
                    }
                }
                (_, Some(d)) if d >= at => {
                    (i, at) = (i - 1, d);
                    while let Some(d) = down(i).filter(|&d| d >= at) {
                        (i, at) = (i - 1, d);
                    }
                }
                _ => {}
            }
            return i;
        }
        let (mut best, mut best_i) = (f64::NEG_INFINITY, i2);
        let consider = |wi: usize, best: &mut f64, best_i: &mut usize| {
            let ll = log_posterior(wi);
            if ll > *best || (ll == *best && wi < *best_i) {
                *best = ll;
                *best_i = wi;
            }
        };
        for wi in (0..N_W).step_by(W_COARSE) {
            consider(wi, &mut best, &mut best_i);
        }
        if best == f64::NEG_INFINITY {
            return i2;
        }
        let centre = best_i;
        for wi in centre.saturating_sub(W_COARSE - 1)..(centre + W_COARSE).min(N_W) {
            if wi != centre {
                consider(wi, &mut best, &mut best_i);
            }
        }
        best_i
    }

    /// Σ K_b of `p` when it says anything about w (two octaves or more), else None.
    fn waviness_evidence(&self, p: &Pooled) -> Option<f64> {
        let n_oct = self.design.n_oct;
        let k: f64 = p.k.iter().take(n_oct).sum();
        let used = p.k.iter().take(n_oct).filter(|&&k| k > 0.0).count();
        (used >= 2 && k > 0.0).then_some(k)
    }

    /// The profile Gamma log-likelihood of pooled statistics with Σ K_b = `k` at the waviness
    /// index `wi`, without the prior (−∞ where the level is not a positive number).
    fn waviness_log_likelihood(&self, p: &Pooled, k: f64, wi: usize) -> f64 {
        let (mut t, mut kl) = (0.0, 0.0);
        for o in 0..self.design.n_oct {
            if p.k[o] > 0.0 {
                t += p.t[o] * self.design.octaves[o].inv_gain[wi];
                kl += p.k[o] * self.design.octaves[o].ln_gain[wi];
            }
        }
        if !(t > 0.0 && t.is_finite()) {
            return f64::NEG_INFINITY;
        }
        -k * t.ln() - kl
    }

    /// Teaches the drive's waviness a closed segment: its data's own waviness and variance, from
    /// the quadratic through its likelihood at three grid points around the index it was
    /// fitted with (the likelihood is close to quadratic in w: each ln C_b is nearly linear).
    /// A segment too short or too smooth to curve its likelihood teaches nothing.
    fn learn_waviness(&mut self, p: &Pooled, wi: usize, x_end: f64) {
        let s = &self.design.settings;
        if s.waviness_prior_sd <= 0.0 {
            return;
        }
        let Some(k) = self.waviness_evidence(p) else {
            return;
        };
        let h = W_LEARN_STEPS;
        let c = wi.clamp(h, N_W - 1 - h);
        let lm = self.waviness_log_likelihood(p, k, c - h);
        let l0 = self.waviness_log_likelihood(p, k, c);
        let lp = self.waviness_log_likelihood(p, k, c + h);
        let hw = h as f64 * W_STEP;
        let curvature = -(lp - 2.0 * l0 + lm) / (hw * hw);
        if !(curvature > 0.0 && curvature.is_finite()) {
            return;
        }
        let w = w_of(c) + (lp - lm) / (2.0 * hw) / curvature;
        if !(w_of(0)..=w_of(N_W - 1)).contains(&w) {
            return;
        }
        self.learnt_w
            .learn(&self.design.settings, w, 1.0 / curvature, x_end);
    }

    /// The first block the waviness of the segment whose blocks are [start, end) is fitted on
    /// (the last `waviness_window_m` of it); pooling from there is the first part of a
    /// segment's fit.
    fn waviness_window_start(&self, start: usize, end: usize) -> usize {
        end.saturating_sub(self.design.w_blocks).max(start)
    }

    /// The waviness index fitted on `pooled` (w = 2 in Welch mode), searched from `near`; the
    /// second part.
    fn waviness_of(&self, pooled: &Pooled, near: usize) -> usize {
        if self.design.settings.mode == SpatialMode::Welch {
            return w2_index();
        }
        self.fit_waviness(pooled, near)
    }

    /// The (level, waviness, octaves) fit of the segment whose blocks are [start, end), starting
    /// at distance `x0`, given its waviness index `wi`; the last part of a segment's fit.
    fn fit_level(&self, start: usize, end: usize, x0: f64, wi: usize) -> Segment {
        if self.design.settings.mode == SpatialMode::Welch {
            let from = end.saturating_sub(self.design.max_avg_blocks).max(start);
            let oldest_abs = self.oldest_abs();
            let (mut k, mut ky) = (0.0, 0.0);
            for b in self.blocks_between(from, end) {
                k += b.kappa;
                ky += b.kappa * b.gd;
            }
            let (oct_lo, oct_hi) = if end > oldest_abs {
                let b = self.block(end - 1 - oldest_abs);
                (b.oct_lo as usize, b.oct_hi as usize)
            } else {
                (0, 0)
            };
            return Segment {
                x_start: x0,
                x_from: self.block_x(from),
                gd: if k > 0.0 { ky / k } else { 0.0 },
                wi: w2_index(),
                oct_lo,
                oct_hi,
                interim: false,
            };
        }
        let mut from = end.saturating_sub(self.design.max_avg_blocks).max(start);
        let mut pooled = self.pool(from, end, x0);
        let (mut gd, mut oct_lo, mut oct_hi) = self.level(&pooled, wi);
        // Lepski's rule: the window doubles while its level lies within every shorter window's
        // interval, ln Ĝ ± extension_sigmas / √K (K the pooled Gamma shape).
        let mut intervals = [(0.0, 0.0); MAX_EXTENSIONS];
        let sigmas = self.design.settings.extension_sigmas;
        let oldest = self.oldest_abs().max(start);
        let mut len = self.design.max_avg_blocks;
        for n in 0..MAX_EXTENSIONS {
            if gd.is_nan() || gd <= 0.0 || len >= self.design.ext_avg_blocks || from <= oldest {
                break;
            }
            let k: f64 = pooled.k.iter().sum();
            intervals[n] = (gd.ln(), sigmas * (self.dispersion.phi / k).sqrt());
            len = (2 * len).min(self.design.ext_avg_blocks);
            let longer_from = end.saturating_sub(len).max(oldest);
            let longer = self.pool(longer_from, end, x0);
            let (g, lo, hi) = self.level(&longer, wi);
            let agrees = g > 0.0
                && intervals[..=n]
                    .iter()
                    .all(|&(ln_g, half_width)| (g.ln() - ln_g).abs() <= half_width);
            if !agrees {
                break;
            }
            (gd, oct_lo, oct_hi, from, pooled) = (g, lo, hi, longer_from, longer);
        }
        Segment {
            x_start: x0,
            x_from: self.block_x(from),
            gd,
            wi,
            oct_lo,
            oct_hi,
            interim: false,
        }
    }

    /// Start distance of absolute block `abs`, or of the nearest one kept (a level never
    /// averages blocks that have left the ring; 0 before any block).
    fn block_x(&self, abs: usize) -> f64 {
        if self.blocks_len == 0 {
            return 0.0;
        }
        let oldest = self.oldest_abs();
        let i = abs.saturating_sub(oldest).min(self.blocks_len - 1);
        self.block(i).x_start
    }

    /// Starts the change test of the newest block: per-octave prefix sums of the Gamma shapes
    /// and shape-weighted levels over the blocks searched. Returns false when there is nothing
    /// to test.
    fn change_test_begin(&mut self) -> bool {
        let oldest_abs = self.oldest_abs();
        let start = self
            .seg_start
            .max(oldest_abs)
            .max(self.n_blocks.saturating_sub(self.design.hist_blocks));
        let n = self.n_blocks - start;
        if n < 2 {
            return false;
        }
        let wi = self.segments[0].wi;
        let n_oct = self.design.n_oct;
        let mut acc = ChangePrefix::default();
        self.change_prefix[0] = acc;
        for i in 0..n {
            let b = self.block(start + i - oldest_abs);
            for (o, oct) in self.design.octaves.iter().enumerate().take(n_oct) {
                if b.mask & (1 << o) != 0 {
                    let kb = b.k[o];
                    let yb = b.ke[o] * oct.inv_gain[wi];
                    acc.k[o] += kb;
                    acc.y[o] += yb;
                    acc.k_all += kb;
                    acc.y_all += yb;
                }
            }
            self.change_prefix[i + 1] = acc;
        }
        let (k_all, y_all) = (acc.k_all, acc.y_all);
        if !(k_all > 0.0 && y_all > 0.0 && y_all.is_finite()) {
            return false;
        }
        self.block_work.scan = ChangeScan {
            start,
            n,
            wi,
            full: k_ln_g(k_all, y_all / k_all),
            next_j: 1,
            ..ChangeScan::default()
        };
        true
    }

    /// Scans the splits j of the change test up to (not including) `j_end`: the generalised
    /// likelihood ratio of one level shift with j = the first block of the new level.
    ///
    /// On a step down, octave o of the first `change_skip[o]` blocks after the split counts on
    /// neither side: its filter still rings with the rougher road before the split, which read
    /// as the old level, placed the split 1–2 m late and slowed the detection (measured on
    /// class-centre roads: with a 2 s look-ahead the median lag of a step down fell from 2 m to
    /// 0). After a step up the new road's energy swamps the old one's ringing at once, and
    /// leaving blocks out there let the split move early, so a step up uses every block.
    fn change_test_scan(&mut self, j_end: usize) {
        let mut sc = self.block_work.scan;
        let n = sc.n;
        let n_oct = self.design.n_oct;
        let last = self.change_prefix[n];
        for j in sc.next_j..j_end.min(n) {
            let before = &self.change_prefix[j];
            let (k1, y1) = (before.k_all, before.y_all);
            // After the split: every block.
            let (mut k2, mut y2) = (last.k_all - k1, last.y_all - y1);
            if k1 <= 1e-12 {
                continue;
            }
            // The direction from every block: choosing the lower of the two levels after the
            // split would test the more extreme of two statistics (more false changes). A step
            // down then leaves the ringing blocks out.
            let mut step_down = false;
            if k2 > 1e-12 && y2 / k2 < y1 / k1 {
                let (mut k2_settled, mut y2_settled) = (0.0, 0.0);
                for o in 0..n_oct {
                    let settled = &self.change_prefix[(j + self.design.change_skip[o]).min(n)];
                    k2_settled += last.k[o] - settled.k[o];
                    y2_settled += last.y[o] - settled.y[o];
                }
                if k2_settled > 1e-12 {
                    k2 = k2_settled;
                    y2 = y2_settled;
                    step_down = true;
                }
            }
            if k2 <= 1e-12 {
                continue;
            }
            let (g1, g2) = (y1 / k1, y2 / k2);
            // With g the pooled level, the ratio is −2 Σ k_i ln(g_i/g), and −ln r ≤ 1/r − 1:
            // a split whose bound cannot beat the best so far needs none of its logarithms
            // (the best split and its ratio are those of the full scan, bit for bit).
            let g = (y1 + y2) / (k1 + k2);
            if g1 > 0.0 && g2 > 0.0 && g > 0.0 && g.is_finite() {
                let bound = 2.0 * (k1 * (g / g1 - 1.0) + k2 * (g / g2 - 1.0));
                if bound < sc.best - LR_BOUND_MARGIN {
                    continue;
                }
            }
            let full = if step_down {
                k_ln_g(k1 + k2, g)
            } else {
                sc.full
            };
            let lr = 2.0 * (full - k_ln_g(k1, g1) - k_ln_g(k2, g2));
            if lr > sc.best {
                sc.best = lr;
                sc.best_j = j;
                sc.best_g2 = g2;
            }
        }
        sc.next_j = j_end.min(n).max(sc.next_j);
        self.block_work.scan = sc;
    }

    /// Ends the change test: restarts the segment at the best split if its ratio exceeds the
    /// threshold; true when it did (the old segment's final fit is then due). Under it but
    /// above the provisional threshold, the split's level becomes the provisional decision.
    fn change_test_decide(&mut self) -> bool {
        let mut sc = self.block_work.scan;
        // Quasi-likelihood: the ratio of Gamma energies divided by their learnt dispersion.
        sc.best /= self.dispersion.phi;
        let h = self.design.thresholds[(sc.n - 1).min(self.design.thresholds.len() - 1)];
        self.provisional = None;
        if !(sc.best > h && sc.best_j > 0) {
            let hp = self.design.provisional_thresholds.get(sc.n - 1).copied();
            if let Some(hp) = hp
                && sc.best > hp
                && sc.best_j > 0
            {
                // The level after the split, each octave once its filter has settled there;
                // in the first metres, where none has, the change test's own level.
                let split = sc.start + sc.best_j;
                let x_split = self.block(split - self.oldest_abs()).x_start;
                let (gd, oct_lo, oct_hi) =
                    self.level(&self.pool(split, self.n_blocks, x_split), sc.wi);
                self.provisional = if gd > 0.0 {
                    Some(Segment {
                        x_start: x_split,
                        x_from: x_split,
                        gd,
                        wi: sc.wi,
                        oct_lo,
                        oct_hi,
                        interim: false,
                    })
                } else {
                    self.interim_segment(x_split, sc.best_g2, sc.wi)
                };
            }
            return false;
        }
        let oldest_abs = self.oldest_abs();
        let split = sc.start + sc.best_j;
        let x_split = self.block(split - oldest_abs).x_start;
        // The old segment, from its start up to the split, keeps its final estimate: fitted
        // in the next work units; until then it keeps its latest one.
        self.block_work.old = (self.seg_start, split, self.segments[0].x_start);
        // The old segment's running sums stay (up to the split); the new one's are built in
        // the next unit.
        self.chains[1] = Chain {
            end: split.min(self.chains[0].end),
            ..self.chains[0]
        };
        self.chains[0] = Chain::empty(split, x_split, false);
        let wi = self.segments[0].wi;
        let kept = self.segments.len();
        let dropped = self.segments[kept - 1];
        self.segments.copy_within(0..kept - 1, 1);
        // The oldest kept segment also takes over what the dropped one decided, so that no
        // sample still in the look-ahead is left without a segment.
        let oldest = &mut self.segments[kept - 1];
        let x_start = oldest.x_start.min(dropped.x_start);
        if oldest.gd <= 0.0 {
            *oldest = dropped;
        }
        oldest.x_start = x_start;
        // Until the new segment's own octaves have settled, the change test's level after the
        // split decides it: falling back on the old segment would keep a level the test has
        // just rejected (on a step down the top octave's settling alone cost ~2 m of wrong class).
        self.segments[0] = self
            .interim_segment(x_split, sc.best_g2, wi)
            .unwrap_or(Segment {
                x_start: x_split,
                wi,
                ..Segment::default()
            });
        self.seg_start = split;
        self.dispersion
            .split(split, self.design.dispersion_chunk_blocks);
        true
    }

    /// An interim segment from `x_start` at the change test's level `gd` (None when that is
    /// not a usable level); its octave range is the current segment's.
    fn interim_segment(&self, x_start: f64, gd: f64, wi: usize) -> Option<Segment> {
        (gd > 0.0 && gd.is_finite()).then(|| Segment {
            x_start,
            x_from: x_start,
            gd,
            wi,
            oct_lo: self.segments[0].oct_lo,
            oct_hi: self.segments[0].oct_hi,
            interim: true,
        })
    }

    /// The current segment's fit given its waviness index `wi` (from `fit_segment_waviness`).
    fn update_current(&mut self, wi: usize) {
        let start = self.seg_start;
        let n = self.n_blocks - start;
        let fit = self.fit_level(start, self.n_blocks, self.segments[0].x_start, wi);
        // Only the drive's first segment waits for `min_average_m`; a detected change already
        // carries the evidence of its blocks.
        let first_segment = self.segments[1].gd <= 0.0;
        let decided = n >= 1 && (!first_segment || n >= self.design.min_avg_blocks) && fit.gd > 0.0;
        if decided {
            self.segments[0] = fit;
            self.keep_snapshot();
        } else if !self.segments[0].interim {
            self.segments[0].gd = 0.0;
        }
    }

    /// Closes the running block if it is full.
    fn finish_block(&mut self) {
        let v_min = self.block_v_min;
        let v_max = self.block_v_max;
        let count = self.block_count;
        let tainted = self.block_tainted;
        let x_start = self.block_x_start;
        let sums = self.block_sum;
        self.block_sum = [0.0; MAX_OCT];
        self.block_count = 0;
        self.block_tainted = false;
        self.block_x_start = self.next_grid_x;
        self.block_v_min = f64::INFINITY;
        self.block_v_max = 0.0;
        let len_m = count as f64 * self.design.dx;
        let x_end = x_start + len_m;
        let bad = tainted || count == 0 || v_max.is_nan() || v_max <= 0.0;
        let mut b = Block {
            len_m,
            x_start,
            ..Block::default()
        };
        // The interpolation onto the grid passes less of the top octaves the faster the car
        // goes (0.88 of a sinusoid's power at 0.25 cycles/sample, 0.63 at 0.36): divided out,
        // so the fitted slope does not depend on speed.
        let v_mid = 0.5 * (v_min + v_max);
        let (road_gd, road_wi) = self.noise_reference();
        let max_noise = self.design.settings.max_noise_ratio;
        // (noise share, octave) of the cleanest octave the noise test left out.
        let mut cleanest_left_out: Option<(f64, usize)> = None;
        let observer = self.design.observer_at(v_mid);
        for o in 0..self.design.n_oct {
            let oct = &self.design.octaves[o];
            let (share, noise) = observer[o];
            let measured =
                sums[o] / count.max(1) as f64 / oct.interp_pass_at(v_mid, self.design.fs) / share;
            // The sensors' noise adds its own energy: taken off, never below a tenth of what
            // was measured.
            let e = (measured - noise).max(0.1 * measured);
            // An octave the observer hardly passes is its prior's, not the road's.
            let unobserved = share < self.design.settings.min_observer_share;
            if bad
                || unobserved
                || !oct.supported(v_min, v_max, self.design.fs, &self.design.settings)
                || !e.is_finite()
            {
                // The octave's filter must settle again before its output counts.
                self.valid_from_x[o] = x_end + oct.settle_m;
                continue;
            }
            b.e[o] = e;
            if x_start < self.valid_from_x[o] {
                continue;
            }
            // An octave the noise would swamp at the road's level is left out.
            let noise_share = noise * oct.inv_gain[road_wi] / road_gd;
            if max_noise > 0.0 && noise_share > max_noise {
                if cleanest_left_out.is_none_or(|(cleanest, _)| noise_share < cleanest) {
                    cleanest_left_out = Some((noise_share, o));
                }
                continue;
            }
            b.mask |= 1 << o;
        }
        // Never all of them: a block with no octave could not show the road getting rougher.
        if b.mask == 0
            && let Some((_, o)) = cleanest_left_out
        {
            b.mask |= 1 << o;
        }
        if bad {
            self.queue_screen(Screen::Gap);
            return;
        }
        if b.mask == 0 {
            return;
        }
        self.queue_screen(Screen::Block(b));
    }

    /// A block's level in the event octaves over `seg`'s, and its Gamma shape there.
    fn event_ratio(&self, b: &Block, seg: &Segment) -> (f64, f64) {
        let mut event_mask = self.design.event_mask & b.mask;
        if event_mask == 0 {
            // At speeds where the event octaves are not supported: the highest one that is.
            event_mask = b.mask & b.mask.wrapping_neg();
        }
        let (g, k) = self.block_level(b, seg.wi, event_mask);
        (g / seg.gd, k)
    }

    /// The block's level in the hump octaves over the segment's, and its Gamma shape (0 where
    /// none of them is in the block).
    fn hump_ratio(&self, b: &Block, seg: &Segment) -> (f64, f64) {
        let mask = self.design.hump_mask & b.mask;
        if mask == 0 {
            return (0.0, 0.0);
        }
        let (g, k) = self.block_level(b, seg.wi, mask);
        (g / seg.gd, k)
    }

    /// Forgets the held run.
    fn clear_held(&mut self) {
        self.held_len = 0;
        self.held_hump = false;
        self.held_top_sum = 0.0;
        self.held_hump_sum = 0.0;
    }

    /// Passes the held run on in order, as road.
    fn release_held(&mut self) {
        for i in 0..self.held_len {
            let h = self.held[i];
            self.push_block(h);
        }
        self.clear_held();
    }

    /// The short-event test: a block far above the segment's level in the event octaves is held
    /// back; a short run of them is an event, a long one a change of road. A run that starts
    /// in the hump octaves alone (a smooth hump, whose slope lies below the event octaves) goes
    /// on while they stay above, for up to `hump_max_m`; once its event octaves have read more
    /// than [`HUMP_TOP_SHARE`] of its hump octaves' level, it is a rougher road.
    fn screen_block(&mut self, mut b: Block) {
        let seg = self.segments[0];
        // Test only against a level with a few metres of evidence behind it.
        let evidence = self.n_blocks - self.seg_start >= EVENT_MIN_BLOCKS;
        let holding = self.held_len > 0;
        // A run, once started, needs less to go on (see `event_end_factor`).
        let f = if holding {
            self.design.event_end_factor
        } else {
            self.design.event_factor
        };
        let (mut top, mut hump, mut top_ratio, mut hump_ratio) = (false, false, 0.0, 0.0);
        if seg.gd > 0.0 && evidence {
            let (ratio, k) = self.event_ratio(&b, &seg);
            let (h_ratio, hump_k) = self.hump_ratio(&b, &seg);
            top = k > 0.0 && ratio > f;
            hump = hump_k > 0.0 && h_ratio > f && (holding || b.x_start >= self.hump_from_x);
            top_ratio = if k > 0.0 { ratio } else { 1.0 };
            hump_ratio = h_ratio;
        }
        // A run goes on in the octaves it started in: a short event's in the event octaves, a
        // hump's in the hump octaves.
        let (outlier, humped) = if holding {
            (if self.held_hump { hump } else { top }, self.held_hump)
        } else {
            (top || hump, hump && !top)
        };
        if outlier {
            let limit = if humped {
                self.design.hump_held_max
            } else {
                self.design.held_max
            };
            // A hump's slope lies below the event octaves; a rougher road raises both.
            let rougher = humped
                && self.held_len >= 1
                && self.held_top_sum + top_ratio
                    > HUMP_TOP_SHARE * (self.held_hump_sum + hump_ratio);
            if self.held_len < limit && !rougher {
                self.held[self.held_len] = b;
                self.held_len += 1;
                self.held_hump = humped;
                self.held_top_sum += top_ratio;
                self.held_hump_sum += hump_ratio;
                return;
            }
            // Too long for a short event: a change of road; release the run in order.
            self.release_held();
            self.push_block(b);
            return;
        }
        if holding {
            let first = self.held[0];
            let last = self.held[self.held_len - 1];
            let x_end = last.x_start + last.len_m;
            // Kept out of the level either way; reported only above the factor the road's own
            // dispersion allows (a patch twice as rough as its stretch is no pothole).
            let peak = self.held[..self.held_len]
                .iter()
                .map(|h| self.event_ratio(h, &seg).0.max(self.hump_ratio(h, &seg).0))
                .fold(0.0, f64::max);
            let min_height = if self.held_hump {
                self.design.settings.hump_min_height_m * self.design.settings.road_scale
            } else {
                0.0
            };
            self.clear_held();
            if peak > self.design.event_factor * self.dispersion.phi {
                self.report_event(first.x_start, x_end, min_height);
            }
            self.hump_from_x = x_end + self.design.settings.hump_max_m;
            // Every octave's filter rings after the event; skip its settling length.
            for (o, oct) in self
                .design
                .octaves
                .iter()
                .enumerate()
                .take(self.design.n_oct)
            {
                self.valid_from_x[o] = self.valid_from_x[o].max(x_end + oct.settle_m);
                if b.x_start < self.valid_from_x[o] {
                    b.mask &= !(1 << o);
                }
            }
            if b.mask == 0 {
                return;
            }
        }
        self.push_block(b);
    }

    /// Sizes the event whose outlying blocks span [xa, xb] from the recent road heights and
    /// queues it for the decision.
    fn report_event(&mut self, xa: f64, xb: f64, min_height_m: f64) {
        // The band-pass lags its input: the event may begin up to half a block earlier.
        let (a, b) = (xa - 0.5 * self.design.settings.block_m, xb);
        // Only the newest heights reach back to a metre before the event (the ring, oldest
        // first, holds room for the longest run).
        let n = self.zring.len();
        let at = |i: usize| self.zring[i];
        let first = (0..n)
            .rev()
            .find(|&i| at(i).0.is_nan() || at(i).0 < a - 1.0)
            .map_or(0, |i| i + 1);
        let (mut s0, mut n0, mut s1, mut n1) = (0.0, 0usize, 0.0, 0usize);
        for (x, z) in (first..n).map(at) {
            if x.is_nan() {
                continue;
            }
            if x < a && x >= a - 1.0 {
                s0 += z;
                n0 += 1;
            } else if x > b && x <= b + 1.0 {
                s1 += z;
                n1 += 1;
            }
        }
        let base = |x: f64| -> f64 {
            match (n0, n1) {
                (0, 0) => 0.0,
                (_, 0) => s0 / n0 as f64,
                (0, _) => s1 / n1 as f64,
                _ => {
                    let (z0, z1) = (s0 / n0 as f64, s1 / n1 as f64);
                    let (c0, c1) = (a - 0.5, b + 0.5);
                    z0 + (z1 - z0) * (x - c0) / (c1 - c0)
                }
            }
        };
        let (mut lo, mut hi) = ((0.0, a), (0.0, a));
        for (x, z) in (first..n).map(at) {
            if x.is_nan() || x < a || x > b {
                continue;
            }
            let d = z - base(x);
            if d < lo.0 {
                lo = (d, x);
            }
            if d > hi.0 {
                hi = (d, x);
            }
        }
        let (height, x_peak) = if -lo.0 > hi.0 { lo } else { hi };
        if height == 0.0 || !height.is_finite() || height.abs() < min_height_m {
            return;
        }
        // Length: the contiguous run around the extreme beyond half of it (ring is oldest first,
        // so distances ascend).
        let (mut x_from, mut x_to) = (x_peak, x_peak);
        let mut run_start: Option<f64> = None;
        for i in first..=n {
            let p = (i < n).then(|| at(i));
            let inside = p.is_some_and(|(x, z)| {
                !x.is_nan()
                    && x >= a
                    && x <= b
                    && (z - base(x)) * height.signum() >= 0.5 * height.abs()
            });
            match (inside, run_start, p) {
                (true, None, Some((x, _))) => run_start = Some(x),
                (false, Some(x0), _) => {
                    let x1 = if i > first { at(i - 1).0 } else { x0 };
                    if x0 <= x_peak && x_peak <= x1 {
                        x_from = x0;
                        x_to = x1;
                    }
                    run_start = None;
                }
                _ => {}
            }
        }
        let length_m = x_to - x_from + self.design.dx;
        let kind = if height > 0.0 {
            FeatureKind::Bump
        } else if length_m < 0.2 * self.design.settings.road_scale {
            FeatureKind::Joint
        } else {
            FeatureKind::Pothole
        };
        let ev = RoadEvent {
            kind,
            height_m: height,
            length_m,
            distance_m: x_from,
        };
        if self.events_len == self.events.len() {
            // Keep the newest. Sized for one event per block over the look-ahead at
            // `LOOKAHEAD_MAX_SPEED_MPS`, so the oldest has no sample left to ride on anyway.
            self.events.copy_within(1.., 0);
            self.events_len -= 1;
        }
        self.events[self.events_len] = ev;
        self.events_len += 1;
    }

    /// One grid point of height `z` at distance `x`.
    fn grid_point(&mut self, z: f64, v: f64, tainted: bool) {
        self.zring.pop_front();
        self.zring.push_back((self.next_grid_x, z));
        let Some(zp) = self.prev_grid_z.replace(z) else {
            return;
        };
        let slope = (z - zp) / self.design.dx;
        if self.block_count == 0 {
            self.block_x_start = self.next_grid_x;
        }
        self.block_tainted |= tainted;
        self.block_v_min = self.block_v_min.min(v);
        self.block_v_max = self.block_v_max.max(v);
        match self.design.settings.mode {
            SpatialMode::SlopeEnergy => {
                for (oi, oct) in self
                    .design
                    .octaves
                    .iter()
                    .enumerate()
                    .take(self.design.n_oct)
                {
                    let mut y = slope;
                    for (si, sec) in oct.sections.iter().enumerate() {
                        y = sec.process(&mut self.filt[oi][si], y);
                    }
                    self.block_sum[oi] += y * y;
                }
                self.block_count += 1;
                if self.block_count >= self.design.grid_per_block {
                    self.finish_block();
                }
            }
            SpatialMode::Welch => self.welch_point(slope),
        }
    }

    fn welch_point(&mut self, slope: f64) {
        let (Some(w), Some(wd)) = (self.welch.as_mut(), self.design.welch.as_ref()) else {
            return;
        };
        let n = w.ring.len();
        w.ring[w.pos] = slope;
        w.pos = (w.pos + 1) % n;
        w.filled = (w.filled + 1).min(n);
        w.since_hop += 1;
        self.block_count += 1;
        if w.filled < n || w.since_hop < wd.hop {
            return;
        }
        w.since_hop = 0;
        // Segment (oldest first), mean removed, Hann window.
        let mean = w.ring.iter().sum::<f64>() / n as f64;
        for i in 0..n {
            let v = w.ring[(w.pos + i) % n] - mean;
            w.buf[i] = Complex::new(v * wd.window[i], 0.0);
        }
        wd.fft.process_with_scratch(&mut w.buf, &mut w.scratch);
        let v_min = self.block_v_min;
        let v_max = self.block_v_max;
        let tainted = self.block_tainted;
        let x_start = self.next_grid_x - n as f64 * self.design.dx;
        self.block_v_min = f64::INFINITY;
        self.block_v_max = 0.0;
        self.block_tainted = false;
        self.block_count = 0;
        // The supported octaves (contiguous: support falls off at both ends of the bank).
        let sup = |o: &usize| {
            self.design.octaves[*o].supported(v_min, v_max, self.design.fs, &self.design.settings)
        };
        let (Some(top), Some(bottom)) = (
            (0..self.design.n_oct).find(sup),
            (0..self.design.n_oct).rfind(sup),
        ) else {
            return;
        };
        if tainted {
            return;
        }
        let (lo, hi) = (self.design.octaves[bottom].lo, self.design.octaves[top].hi);
        let df = 1.0 / (n as f64 * self.design.dx);
        let fs_x = 1.0 / self.design.dx;
        let mut sum = 0.0;
        let mut bins = 0usize;
        let k_lo = (lo / df).ceil().max(1.0) as usize;
        let k_hi = ((hi / df).floor() as usize).min(n / 2 - 1);
        for k in k_lo..=k_hi {
            let nk = k as f64 * df;
            // One-sided PSD of the difference slope, whitened by its ideal ISO level.
            let p = 2.0 * w.buf[k].norm_sqr() / (fs_x * wd.window_power);
            let arg = std::f64::consts::PI * nk * self.design.dx;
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
                oct_lo: bottom as u8,
                oct_hi: top as u8,
                ..Block::default()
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
            self.next_grid_x += self.design.dx;
        }
        if guard >= 100_000 {
            self.next_grid_x = x2 + self.design.dx;
        }
    }

    /// The decision for a sample at distance `x` with speed `v`; a queued event at or before
    /// `x` rides on it.
    fn decide(&mut self, x: f64, v: f64) -> Roughness {
        let event = if self.events_len > 0 && x >= self.events[0].distance_m {
            let e = self.events[0];
            self.events.copy_within(1.., 0);
            self.events_len -= 1;
            Some(e)
        } else {
            None
        };
        let unknown = Roughness {
            event,
            ..Roughness::default()
        };
        if v.is_nan() || v.abs() < self.design.settings.min_speed_mps {
            return unknown;
        }
        // The newest decided segment that starts at or before x: segments are newest first.
        // A provisional change, if any, is newer than every segment.
        let provisional = self.provisional.filter(|p| p.gd > 0.0 && x >= p.x_start);
        let centred;
        let seg = match provisional.as_ref() {
            Some(p) => p,
            None => {
                let Some(k) = self
                    .segments
                    .iter()
                    .position(|s| s.gd > 0.0 && x >= s.x_start)
                else {
                    return unknown;
                };
                if self.snapshots.is_empty() {
                    &self.segments[k]
                } else {
                    centred = self.level_for(k, x);
                    &centred
                }
            }
        };
        let key = (seg.gd.to_bits(), seg.wi, seg.oct_lo, seg.oct_hi);
        let d = match self.decision_cache {
            Some((k, d)) if k == key => d,
            _ => {
                let d = self.segment_decision(seg);
                self.decision_cache = Some((key, d));
                d
            }
        };
        if !(d.gd > 0.0 && d.gd.is_finite()) {
            return unknown;
        }
        Roughness {
            freq_hz: d.n_c * v.abs(),
            amplitude_m: d.amplitude_m,
            // Temporal displacement PSD at freq_hz: Gd(n_c)/v.
            psd_m2_per_hz: d.gd * d.shape / v.abs(),
            gd_n0_m3: d.gd,
            class: d.class,
            waviness: d.w,
            event,
        }
    }

    /// Keeps the current segment's new level for `centred_level`, with the distance its newest
    /// block reached.
    fn keep_snapshot(&mut self) {
        let cap = self.design.snapshot_len;
        if cap == 0 || self.blocks_len == 0 {
            return;
        }
        let newest = self.block(self.blocks_len - 1);
        let at = newest.x_start + newest.len_m;
        if self.snapshots.len() >= cap {
            self.snapshots.pop_front();
        }
        self.snapshots.push_back((at, self.segments[0]));
    }

    /// The level that decides a sample at `x` on decided segment `k` (newest first): with
    /// `centred_level`, of the segment's kept levels read before its end whose average holds
    /// x, the longest, and of those as long the one centred nearest x; otherwise (or when none
    /// is kept) its latest, for a closed segment its final fit.
    fn level_for(&self, k: usize, x: f64) -> Segment {
        let seg = self.segments[k];
        if seg.interim {
            return seg;
        }
        let end = if k > 0 {
            self.segments[k - 1].x_start
        } else {
            f64::INFINITY
        };
        // The first level read at or beyond x (they are kept in order of distance): no earlier
        // average can be centred on x.
        let lo = self.snapshots.partition_point(|s| s.0 < x);
        // Of the levels whose average holds x, the longest (the most precise), and of those as
        // long (within a block), the one centred nearest x.
        let block = self.design.settings.block_m * self.design.settings.road_scale;
        let mut best: Option<(f64, f64, Segment)> = None;
        // An average that holds x was read within its longest length past x.
        let scan = self.design.ext_avg_blocks.max(self.design.max_avg_blocks) + 2;
        for (reached, snap) in self.snapshots.range(lo..).take(scan) {
            if *reached >= end {
                break;
            }
            if snap.x_start != seg.x_start || snap.x_from > x {
                continue;
            }
            let length = reached - snap.x_from;
            let off = (0.5 * (snap.x_from + reached) - x).abs();
            let better = match best {
                None => true,
                Some((l, o, _)) => length > l + block || (length > l - block && off < o),
            };
            if better {
                best = Some((length, off, *snap));
            }
        }
        best.map_or(seg, |(_, _, snap)| snap)
    }

    /// What a decision on `seg` says at any speed (see [`SegmentDecision`]).
    fn segment_decision(&self, seg: &Segment) -> SegmentDecision {
        let gd = self.full_scale_gd(seg);
        let scale = self.design.settings.road_scale;
        let w = w_of(seg.wi);
        let (lo, hi) = (
            self.design.octaves[seg.oct_lo.min(MAX_OCT - 1)].lo * scale,
            self.design.octaves[seg.oct_hi.min(MAX_OCT - 1)].hi * scale,
        );
        let n_c = (lo * hi).sqrt();
        let n0 = N0_CYCLES_PER_M;
        // RMS road height over the band: ∫ Gd(n0) (n/n0)^-w dn.
        let band_int = if (w - 1.0).abs() < 1e-9 {
            n0 * (hi / lo).ln()
        } else {
            n0.powf(w) * (lo.powf(1.0 - w) - hi.powf(1.0 - w)) / (w - 1.0)
        };
        SegmentDecision {
            gd,
            class: IsoClass::classify_gd(gd),
            w,
            amplitude_m: (gd * band_int).max(0.0).sqrt() * scale,
            n_c,
            shape: (n_c / n0).powf(-w),
        }
    }

    /// Queues (x, v) of the newest input; returns the input `lookahead` samples back once the
    /// queue holds that many (immediately with no look-ahead).
    fn pending_push(&mut self, x: f64, v: f64) -> Option<(f64, f64)> {
        self.pending.push_back((x, v));
        if self.pending.len() <= self.design.lookahead {
            return None;
        }
        self.pending.pop_front()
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
            _ => 1.0 / self.design.fs,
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
            self.taint_until_x = self.x_m + self.design.settings.settle_m;
        }
        let tainted = !valid || self.x_m < self.taint_until_x;
        if v >= self.design.settings.min_speed_mps || self.n_hist == 0 {
            self.feed(self.x_m, if z.is_finite() { z } else { 0.0 }, v, tainted);
        }
        self.work();
        let x = self.x_m;
        let out = self.pending_push(x, v)?;
        Some(self.decide(out.0, out.1))
    }

    fn lag_samples(&self) -> usize {
        self.design.lookahead
    }

    fn finish(&mut self, out: &mut dyn FnMut(Roughness)) {
        self.work_all();
        while let Some((x, v)) = self.pending.pop_front() {
            let r = self.decide(x, v);
            out(r);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::RoadOutput;
    use crate::sim::rng::Rng;

    /// Sum-of-harmonics ISO road (w = 2) over the ISO band, evaluated at distance x.
    struct Harmonics {
        n: Vec<f64>,
        amp: Vec<f64>,
        phase: Vec<f64>,
    }

    impl Harmonics {
        fn new(gd: f64, length_m: f64, seed: u64) -> Harmonics {
            Harmonics::with_w(gd, 2.0, length_m, seed)
        }
        fn with_w(gd: f64, w: f64, length_m: f64, seed: u64) -> Harmonics {
            let mut rng = Rng::new(seed);
            let dn = 1.0 / length_m;
            let (a, b) = DEFAULT_BAND_CYCLES_PER_M;
            let (mut n, mut amp, mut phase) = (vec![], vec![], vec![]);
            let mut k = (a / dn).ceil();
            while k * dn <= b {
                let ni = k * dn;
                n.push(ni);
                amp.push((2.0 * gd * (ni / N0_CYCLES_PER_M).powf(-w) * dn).sqrt());
                phase.push(rng.uniform_range(0.0, std::f64::consts::TAU));
                k += 1.0;
            }
            Harmonics { n, amp, phase }
        }
        /// The harmonics below `n` cycles/m and those at or above it.
        fn split_at(&self, n: f64) -> (Harmonics, Harmonics) {
            let part = |keep: &dyn Fn(f64) -> bool| {
                let mut h = Harmonics {
                    n: vec![],
                    amp: vec![],
                    phase: vec![],
                };
                for ((&ni, &a), &p) in self.n.iter().zip(&self.amp).zip(&self.phase) {
                    if keep(ni) {
                        h.n.push(ni);
                        h.amp.push(a);
                        h.phase.push(p);
                    }
                }
                h
            };
            (part(&|ni| ni < n), part(&|ni| ni >= n))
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

    /// A valid road height `z` at time `t` and speed `v`.
    fn road_input(t: f64, v: f64, z: f64) -> ClassifierInput {
        ClassifierInput {
            t_s: t,
            v_mps: v,
            road: RoadOutput {
                z_r_hat_m: z,
                valid: true,
            },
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
            let input = road_input(t, v, road(x));
            if let Some(r) = cls.step(&input) {
                out.push(r);
            }
        }
        cls.finish(&mut |r| out.push(r));
        xs.into_iter().zip(out).collect()
    }

    #[test]
    fn a_smoothed_decision_reads_the_level_around_the_sample_not_behind_it() {
        use crate::iso8608::class_coordinate;
        // A class-B road whose roughness drifts up one class over 800 m (its heights scaled by
        // 2^(x/800): far too slow for the change test). Live, the level averages the road
        // behind the sample and reads low by the drift over half the average; smoothed, the
        // average is centred on the sample.
        let base = IsoClass::B.gd_geometric_mean_m3();
        let truth = |x: f64| class_coordinate(base) + x / 800.0;
        let live = SpatialClassifierSettings {
            waviness_prior_sd: 0.0,
            ..SpatialClassifierSettings::default()
        };
        let smoothed = live.clone().smoothed();
        let speed = 20.0;
        let (mut bias_live, mut bias_smoothed, mut n) = (0.0, 0.0, 0usize);
        for seed in 1..=4 {
            let road = Harmonics::new(base, 1000.0, seed);
            let height = |x: f64| road.at(x) * 2f64.powf(x / 800.0);
            let seconds = 900.0 / speed;
            let mut a = SpatialClassifier::new(&live, 200.0).unwrap();
            let mut b = SpatialClassifier::new(&smoothed, 200.0).unwrap();
            let ra = run(&mut a, &height, &|_| speed, seconds, 200.0);
            let rb = run(&mut b, &height, &|_| speed, seconds, 200.0);
            assert_eq!(ra.len(), rb.len());
            for ((x, la), (_, lb)) in ra.iter().zip(&rb) {
                if !(250.0..750.0).contains(x) {
                    continue;
                }
                assert!(la.gd_n0_m3 > 0.0 && lb.gd_n0_m3 > 0.0, "undecided at {x} m");
                bias_live += class_coordinate(la.gd_n0_m3) - truth(*x);
                bias_smoothed += class_coordinate(lb.gd_n0_m3) - truth(*x);
                n += 1;
            }
        }
        let (bias_live, bias_smoothed) = (bias_live / n as f64, bias_smoothed / n as f64);
        assert!(
            bias_live < -0.05,
            "live {bias_live}, smoothed {bias_smoothed}"
        );
        assert!(
            bias_smoothed.abs() < 0.2 * bias_live.abs(),
            "live {bias_live}, smoothed {bias_smoothed}"
        );
    }

    #[test]
    fn a_road_whose_roughness_wanders_is_not_cut_at_every_patch() {
        use crate::sim::road_ifft::{Patchiness, RoughRoad, RoughRoadSpec, Stretch};
        // 3.6 km of one class-C section at 20 m/s: stationary, and with its local power
        // log-normal (sd 0.5 in ln power, correlated over 10 m) about the same level.
        let road = |patchy: bool| {
            let c = IsoClass::C;
            let stretch = Stretch {
                class: c,
                length_m: 3700.0,
                gd_n0_m3: c.gd_geometric_mean_m3(),
                waviness: 2.0,
            };
            let mut spec = RoughRoadSpec::new(11, vec![stretch]);
            spec.patchiness = patchy.then_some(Patchiness {
                sd_ln_power: 0.5,
                length_m: 10.0,
            });
            RoughRoad::build(&spec).unwrap()
        };
        let classify = |road: &RoughRoad, memory_m: f64| -> (f64, f64, usize) {
            let settings = SpatialClassifierSettings {
                dispersion_memory_m: memory_m,
                ..SpatialClassifierSettings::default()
            };
            let mut cls = SpatialClassifier::new(&settings, 200.0).unwrap();
            let out = run(&mut cls, &|x| road.height_at(x), &|_| 20.0, 180.0, 200.0);
            let scored: Vec<_> = out.iter().filter(|(x, _)| *x > 200.0).collect();
            let right = scored
                .iter()
                .filter(|(_, r)| r.class == Some(IsoClass::C))
                .count();
            (
                100.0 * right as f64 / scored.len() as f64,
                cls.current_dispersion(),
                out.iter().filter(|(_, r)| r.event.is_some()).count(),
            )
        };
        let stationary = road(false);
        let (exact_on, phi, _) = classify(&stationary, 1000.0);
        let (exact_off, _, _) = classify(&stationary, 0.0);
        assert!(phi < 1.1, "stationary road: dispersion {phi:.3}");
        assert!(
            (exact_on - exact_off).abs() < 0.5,
            "stationary road: {exact_on:.2} % learnt against {exact_off:.2} % off"
        );
        let patchy = road(true);
        let (exact_on, phi, events_on) = classify(&patchy, 1000.0);
        let (exact_off, phi_off, events_off) = classify(&patchy, 0.0);

        assert_eq!(phi_off, 1.0);
        assert!(phi > 1.5, "patchy road: dispersion {phi:.3}");
        assert!(
            exact_on > exact_off + 3.0,
            "patchy road: {exact_on:.2} % learnt against {exact_off:.2} % off"
        );
        // Its roughest patches are kept out of the level but are no potholes (3.6 km here:
        // 9 reports without the dispersion, 2 with it).
        assert!(
            events_on * 2 < events_off,
            "patchy road: {events_on} events reported with the dispersion, {events_off} without"
        );
    }

    #[test]
    fn block_work_keeps_up_when_blocks_come_faster_than_samples() {
        // 50 m/s at 50 Hz: a metre block every 0.02 s is one per sample — more units of work
        // arrive than one per step; the queue must catch up, not grow or drop blocks.
        let gd = IsoClass::C.gd_geometric_mean_m3();
        let road = Harmonics::new(gd, 4000.0, 9);
        let settings = SpatialClassifierSettings {
            max_cycles_per_sample: 0.5,
            min_temporal_body_ratio: 0.0,
            ..SpatialClassifierSettings::default()
        };
        let mut cls = SpatialClassifier::new(&settings, 50.0).unwrap();
        let mut x = 0.0;
        let mut worst_queue = 0;
        for k in 0..3000 {
            let t = k as f64 / 50.0;
            x += 50.0 / 50.0;
            let input = ClassifierInput {
                t_s: t,
                v_mps: 50.0,
                road: RoadOutput {
                    z_r_hat_m: road.at(x),
                    valid: true,
                },
            };
            let _ = cls.step(&input);
            worst_queue =
                worst_queue.max(cls.block_work.incoming.len() + cls.block_work.to_push.len());
        }
        // A run of held blocks released as a change of road enters the queue at once.
        let bound = WORK_SLACK + 1 + cls.design.held_max;
        assert!(
            worst_queue <= bound,
            "queue grew to {worst_queue} (bound {bound})"
        );
        let left = cls.block_work.incoming.len() + cls.block_work.to_push.len();
        assert!(
            left <= WORK_SLACK + 1,
            "{left} units still queued at the end"
        );
        assert_eq!(
            IsoClass::classify_gd(cls.current_gd_n0_m3()),
            Some(IsoClass::C)
        );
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
        let (lo, hi, gain, kappa) = cls.design().band_constants(0).unwrap();
        let ideal = (std::f64::consts::TAU * N0_CYCLES_PER_M).powi(2) * (hi - lo);
        assert!(
            (gain / ideal - 1.0).abs() < 0.15,
            "gain {gain} ideal {ideal}"
        );
        assert!(kappa > 0.0, "kappa {kappa}");
        // The octaves together carry about as many degrees of freedom per metre as the whole
        // band's width (the overlap correction removes the skirts' double counting).
        let mut total = 0.0;
        let mut i = 0;
        while let Some((_, _, _, k)) = cls.design().band_constants(i) {
            total += k;
            i += 1;
        }
        let (blo, bhi) = SpatialClassifierSettings::default().band_cycles_per_m;
        eprintln!("octaves {i}, total kappa {total}, band width {}", bhi - blo);
        assert_eq!(i, ((bhi / blo).log2().ceil() as usize).min(8));
        assert!(
            total > 0.7 * (bhi - blo) && total < 1.5 * (bhi - blo),
            "total kappa {total}"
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

    /// The rig car (the team's sensors on a fifth of the road: noise-limited) with the
    /// realistic noise, and its observer's design.
    fn noisy_rig_car() -> (
        crate::vehicle::VehicleConfig,
        Arc<crate::observe::KalmanDesign>,
    ) {
        let mut car = crate::vehicle::VehicleConfig::preset("inove").unwrap();
        car.noise = crate::vehicle::SensorNoise::REALISTIC;
        let settings = crate::observe::KalmanSettings {
            mass_adaptation: crate::observe::MassAdaptSettings {
                enabled: false,
                ..Default::default()
            },
            ..Default::default()
        };
        let design = crate::observe::KalmanDesign::new(&car, &settings).unwrap();
        (car, Arc::new(design))
    }

    /// The observer's estimates of a drive of `car` over `spec`'s road with the realistic noise.
    fn observed(
        car: &crate::vehicle::VehicleConfig,
        design: &Arc<crate::observe::KalmanDesign>,
        spec: &crate::sim::ScenarioSpec,
    ) -> Vec<ClassifierInput> {
        use crate::pipeline::RoadObserver;
        let opts = crate::sim::quarter_car::SimulationOptions {
            noise: crate::vehicle::SensorNoise::REALISTIC,
            noise_seed: 9,
            ..Default::default()
        };
        let drive = crate::sim::quarter_car::simulate(spec, &car.quarter_car, &opts, None).unwrap();
        let mut obs = crate::observe::KalmanObserver::from_design(Arc::clone(design));
        let mut out = Vec::new();
        let mut k = 0;
        let mut push = |o: RoadOutput, out: &mut Vec<ClassifierInput>| {
            let m = &drive.samples[k].m;
            out.push(ClassifierInput {
                t_s: m.t_s,
                v_mps: m.v_mps,
                road: o,
            });
            k += 1;
        };
        for s in &drive.samples {
            if let Some(o) = obs.step(&s.m) {
                push(o, &mut out);
            }
        }
        obs.finish(&mut |o| push(o, &mut out));
        out
    }

    #[test]
    fn the_noise_table_is_what_the_sensors_noise_puts_into_each_octave() {
        // A flat road driven by the noise-limited rig car: the block energies (nothing taken
        // off) are the noise's alone, and per octave what the design's table says.
        let (car, kalman) = noisy_rig_car();
        let mut spec = crate::sim::scenario::build_scenario("sine", &car, 1).unwrap();
        spec.duration_s = 300.0;
        spec.road.temporal = Some(crate::sim::TemporalRoadSpec::Sine {
            freq_hz: 1.0,
            amp_m: 0.0,
        });
        let inputs = observed(&car, &kalman, &spec);
        let settings = SpatialClassifierSettings {
            min_observer_share: 0.0,
            max_noise_ratio: 0.0,
            ..SpatialClassifierSettings::default()
        };
        let share = |lo: f64, hi: f64, v: f64| kalman.road_power_share(lo, hi, v);
        let bare = Arc::new(
            SpatialDesign::with_observer_pass(&settings, 200.0, &share, &|_, _| 0.0).unwrap(),
        );
        let with_noise = SpatialDesign::with_observer_pass(&settings, 200.0, &share, &|f, v| {
            kalman.noise_psd(f, v)
        })
        .unwrap();
        let mut cls = SpatialClassifier::from_design(Arc::clone(&bare));
        // Every block of the drive, as each enters the ring.
        let mut blocks = Vec::new();
        let mut seen = 0;
        for input in &inputs {
            cls.step(input);
            let new = cls.n_blocks - seen;
            blocks.extend((cls.blocks_len - new..cls.blocks_len).map(|i| *cls.block(i)));
            seen = cls.n_blocks;
        }
        let v = inputs[inputs.len() / 2].v_mps;
        let mut checked = 0;
        for o in 0..bare.n_oct {
            let (mut sum, mut count) = (0.0, 0);
            for b in &blocks {
                if b.mask & (1 << o) != 0 {
                    sum += b.e[o];
                    count += 1;
                }
            }
            if count < 1000 {
                continue;
            }
            let measured = sum / count as f64;
            let table = with_noise.observer_at(v)[o].1;
            assert!(
                (measured / table - 1.0).abs() < 0.15,
                "octave {o} at {v} m/s: blocks {measured:.3e}, table {table:.3e} ({count} blocks)"
            );
            checked += 1;
        }
        assert!(checked >= 3, "{checked} octaves checked");
    }

    #[test]
    fn octaves_the_noise_swamps_or_the_observer_loses_are_left_out_but_never_all() {
        // Class C at 10 m/s. A made-up observer: it loses the octaves below 0.2 cycles/m
        // (share 0.2) and its noise is a flat density of `level` m²/Hz.
        let road = Harmonics::new(IsoClass::C.gd_geometric_mean_m3(), 400.0, 21);
        let share = |lo: f64, _hi: f64, _v: f64| if lo < 0.2 { 0.2 } else { 1.0 };
        let masks = |level: f64| -> (Vec<u8>, usize) {
            let settings = SpatialClassifierSettings::default();
            let design =
                SpatialDesign::with_observer_pass(&settings, 200.0, &share, &|_, _| level).unwrap();
            let mut cls = SpatialClassifier::from_design(Arc::new(design));
            let out = run(&mut cls, &|x| road.at(x), &|_| 10.0, 60.0, 200.0);
            let decided = out.iter().filter(|(_, r)| r.class.is_some()).count();
            (
                (0..cls.blocks_len).map(|i| cls.block(i).mask).collect(),
                decided,
            )
        };
        let plain = SpatialDesign::new(&SpatialClassifierSettings::default(), 200.0).unwrap();
        let lost: u8 = (0..plain.n_oct)
            .filter(|&o| plain.octaves[o].lo < 0.2)
            .map(|o| 1u8 << o)
            .sum();
        assert!(lost != 0);
        // No noise: every octave the observer passes counts, none it loses.
        let (clean, decided) = masks(0.0);
        assert!(clean.iter().all(|m| m & lost == 0), "{clean:?}");
        assert!(clean.iter().filter(|m| m.count_ones() >= 3).count() > clean.len() / 2);
        assert!(decided > 10_000);
        // Noise well above the road in every octave: each block keeps its cleanest octave, so
        // the road is still classified.
        let (swamped, decided) = masks(1.0);
        assert!(swamped.iter().all(|m| m.count_ones() == 1), "{swamped:?}");
        assert!(decided > 10_000, "{decided} samples decided");
    }

    #[test]
    fn interpolation_loss_table_matches_the_catmull_rom_response() {
        let table = catmull_rom_power_table();
        // |K(f)|² of the Keys a = −½ kernel, integrated independently (fine rectangle rule).
        let reference = |f: f64| {
            let k = |t: f64| {
                let t = t.abs();
                if t < 1.0 {
                    1.5 * t.powi(3) - 2.5 * t * t + 1.0
                } else if t < 2.0 {
                    -0.5 * t.powi(3) + 2.5 * t * t - 4.0 * t + 2.0
                } else {
                    0.0
                }
            };
            let n = 40_000;
            let dt = 4.0 / n as f64;
            let s: f64 = (0..n)
                .map(|i| {
                    let t = -2.0 + (i as f64 + 0.5) * dt;
                    k(t) * (std::f64::consts::TAU * f * t).cos()
                })
                .sum();
            (s * dt).powi(2)
        };
        for f in [0.0, 0.1, 0.25, 0.36, 0.5] {
            let got = interpolated_power(&table, f);
            assert!(
                (got - reference(f)).abs() < 2e-3,
                "f {f}: {got} vs {}",
                reference(f)
            );
        }
        assert!((interpolated_power(&table, 0.25) - 0.882).abs() < 0.01);
    }

    #[test]
    fn the_same_road_gives_the_same_level_in_town_and_on_the_highway() {
        // The top octave's band edge is 0.1 cycles/sample at 10 m/s and 0.36 at 36 m/s, where
        // the interpolation onto the grid keeps only ~70 % of its power; divided out, both
        // speeds see one level (without the correction the highway fit read w = 2.11 and the
        // level 13 % high).
        let gd = IsoClass::C.gd_geometric_mean_m3();
        let road = Harmonics::new(gd, 2000.0, 7);
        let settings = SpatialClassifierSettings {
            max_cycles_per_sample: 0.375,
            max_average_m: 300.0,
            history_m: 400.0,
            waviness_window_m: 400.0,
            ..SpatialClassifierSettings::default()
        };
        let mut levels = Vec::new();
        for v in [10.0, 36.0] {
            let mut cls = SpatialClassifier::new(&settings, 200.0).unwrap();
            run(&mut cls, &|x| road.at(x), &|_| v, 1200.0 / v, 200.0);
            let (est, w) = (cls.current_gd_n0_m3(), cls.current_waviness());
            eprintln!("{v} m/s: ratio {:.3}, w {w:.2}", est / gd);
            assert!(
                (est / gd - 1.0).abs() < 0.15,
                "{v} m/s: estimate {est} vs {gd}"
            );
            assert!((w - 2.0).abs() < 0.1, "{v} m/s: w {w}");
            levels.push(est);
        }
        assert!((levels[1] / levels[0] - 1.0).abs() < 0.1, "{levels:?}");
    }

    /// Spread (standard deviation) of log4(Ĝd / Gd(x)) over the decided samples in `from_m ..
    /// to_m` of `out`, and its mean.
    fn log4_error_spread(
        out: &[(f64, Roughness)],
        truth: &dyn Fn(f64) -> f64,
        from_m: f64,
        to_m: f64,
    ) -> (f64, f64) {
        let e: Vec<f64> = out
            .iter()
            .filter(|(x, r)| *x >= from_m && *x < to_m && r.gd_n0_m3 > 0.0)
            .map(|(x, r)| (r.gd_n0_m3 / truth(*x)).ln() / 4f64.ln())
            .collect();
        assert!(
            e.len() > 100,
            "{} decided samples in {from_m}..{to_m} m",
            e.len()
        );
        let mean = e.iter().sum::<f64>() / e.len() as f64;
        let var = e.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / e.len() as f64;
        (var.sqrt(), mean)
    }

    #[test]
    fn a_stable_stretch_extends_the_average_and_a_small_shift_stops_it() {
        let gd = IsoClass::C.gd_geometric_mean_m3();
        // The waviness held at 2, so that what moves is the level's average alone.
        let extended = SpatialClassifierSettings {
            waviness_prior_sd: 0.0,
            ..SpatialClassifierSettings::default()
        };
        assert!(extended.extended_average_m > extended.max_average_m);
        let fixed = SpatialClassifierSettings {
            extended_average_m: 0.0,
            ..extended
        };
        let v = 25.0;
        let drive = |settings: &SpatialClassifierSettings, road: &dyn Fn(f64) -> f64| {
            let mut cls = SpatialClassifier::new(settings, 200.0).unwrap();
            run(&mut cls, road, &|_| v, 1600.0 / v, 200.0)
        };
        // One road: the longer average cuts the level's scatter.
        let road = Harmonics::new(gd, 4000.0, 21);
        let truth = |_: f64| gd;
        let (on, on_bias) =
            log4_error_spread(&drive(&extended, &|x| road.at(x)), &truth, 300.0, 1600.0);
        let (off, off_bias) =
            log4_error_spread(&drive(&fixed, &|x| road.at(x)), &truth, 300.0, 1600.0);
        eprintln!("spread {on:.4} (bias {on_bias:+.4}) against {off:.4} ({off_bias:+.4})");
        assert!(on < 0.85 * off, "extended spread {on:.4} against {off:.4}");
        // A shift of a third of a class at 800 m, too small for the change test to restart at
        // once: the extension stops at it, so the level after it is no slower to follow.
        let after = Harmonics::new(gd * 4f64.powf(1.0 / 3.0), 4000.0, 22);
        let shifted = |x: f64| if x < 800.0 { road.at(x) } else { after.at(x) };
        let truth = |x: f64| {
            if x < 800.0 {
                gd
            } else {
                gd * 4f64.powf(1.0 / 3.0)
            }
        };
        let (_, on_bias) = log4_error_spread(&drive(&extended, &shifted), &truth, 820.0, 950.0);
        let (_, off_bias) = log4_error_spread(&drive(&fixed, &shifted), &truth, 820.0, 950.0);
        eprintln!("after the shift: bias {on_bias:+.4} against {off_bias:+.4}");
        assert!(
            on_bias.abs() <= off_bias.abs() + 0.03,
            "{on_bias} against {off_bias}"
        );
    }

    #[test]
    fn bursts_of_changes_within_the_look_ahead_leave_no_sample_without_a_class() {
        // Step downs from E to A, each seen as a burst of changes while the octaves' ringing
        // decays, and a stretch alternating every 4 m: at 30 m/s the 2 s look-ahead holds 60 m,
        // more changes than segments are kept. Every sample after the first decision must still
        // get one.
        let rough = Harmonics::new(IsoClass::E.gd_geometric_mean_m3(), 4000.0, 31);
        let smooth = Harmonics::new(IsoClass::A.gd_geometric_mean_m3(), 4000.0, 32);
        let road = |x: f64| {
            let rough_here = if x < 600.0 {
                (x / 100.0).floor() as i64 % 2 == 0
            } else if x < 800.0 {
                (x / 4.0).floor() as i64 % 2 == 0
            } else {
                false
            };
            if rough_here {
                rough.at(x)
            } else {
                smooth.at(x)
            }
        };
        let settings = SpatialClassifierSettings {
            lookahead_s: 2.0,
            ..SpatialClassifierSettings::default()
        };
        let mut cls = SpatialClassifier::new(&settings, 200.0).unwrap();
        let out = run(&mut cls, &road, &|_| 30.0, 1000.0 / 30.0, 200.0);
        let first = out
            .iter()
            .position(|(_, r)| r.class.is_some())
            .expect("no decision at all");
        let undecided: Vec<f64> = out[first..]
            .iter()
            .filter(|(_, r)| r.class.is_none())
            .map(|(x, _)| *x)
            .collect();
        assert!(
            undecided.is_empty(),
            "{} samples without a class, first at {:?} m",
            undecided.len(),
            undecided.first()
        );
        // The smooth stretches read as smooth away from their edges.
        let inside: Vec<_> = out
            .iter()
            .filter(|(x, _)| (120.0..190.0).contains(x) || (320.0..390.0).contains(x))
            .collect();
        let right = inside
            .iter()
            .filter(|(_, r)| r.class == Some(IsoClass::A))
            .count();
        assert!(
            right as f64 > 0.95 * inside.len() as f64,
            "{right} of {} samples of the smooth stretches read A",
            inside.len()
        );
    }

    #[test]
    fn waviness_away_from_two_is_fitted_and_the_class_stays_right() {
        // Over 400 m of the true road at 12 m/s; the fixed-w = 2 constant would read the
        // w = 1.6 road ≈ 0.6 class high and the w = 2.4 road ≈ 0.6 class low.
        for (i, (w, class)) in [
            (1.6, IsoClass::C),
            (2.4, IsoClass::D),
            (1.6, IsoClass::B),
            (2.4, IsoClass::E),
        ]
        .into_iter()
        .enumerate()
        {
            let gd = class.gd_geometric_mean_m3();
            let road = Harmonics::with_w(gd, w, 600.0, 40 + i as u64);
            let settings = SpatialClassifierSettings {
                lookahead_s: 0.0,
                ..SpatialClassifierSettings::default()
            };
            let mut cls = SpatialClassifier::new(&settings, 200.0).unwrap();
            let out = run(&mut cls, &|x| road.at(x), &|_| 12.0, 34.0, 200.0);
            let late: Vec<&Roughness> = out
                .iter()
                .filter(|(x, _)| *x > 200.0)
                .map(|(_, r)| r)
                .collect();
            let right = late.iter().filter(|r| r.class == Some(class)).count();
            let w_hat = cls.current_waviness();
            let err = (cls.current_gd_n0_m3() / gd).log(4.0);
            eprintln!(
                "w {w} {class}: w_hat {w_hat:.3}, log4 error {err:.3}, right {right}/{}",
                late.len()
            );
            assert!((w_hat - w).abs() < 0.15, "w {w}: fitted {w_hat}");
            assert!(err.abs() < 0.25, "w {w}: log4 error {err}");
            assert!(
                right as f64 > 0.9 * late.len() as f64,
                "w {w}: {right}/{}",
                late.len()
            );
            assert!(late.iter().all(|r| r.waviness > 1.0 && r.waviness < 3.0));
            // With w fixed at 2 the same road is read a class off or more often than not.
            let fixed = SpatialClassifierSettings {
                waviness_prior_sd: 0.0,
                ..settings.clone()
            };
            let mut cls2 = SpatialClassifier::new(&fixed, 200.0).unwrap();
            run(&mut cls2, &|x| road.at(x), &|_| 12.0, 34.0, 200.0);
            let err2 = (cls2.current_gd_n0_m3() / gd).log(4.0);
            assert!(
                err2.abs() > 2.0 * err.abs().max(0.1),
                "fixed-w error {err2} vs {err}"
            );
        }
    }

    /// A drive on roads that all have one waviness other than 2 (stretches of 80 m, classes
    /// B–D, the true road at 12 m/s): a class per sample and the drive's last fitted w, with
    /// `settings`: the share of samples classified right, the mean |ŵ − w| and the mean
    /// |log4(Ĝd/Gd)|, from the second kilometre on.
    fn one_waviness_drive(settings: &SpatialClassifierSettings, w: f64) -> (f64, f64, f64) {
        let classes = [
            IsoClass::C,
            IsoClass::B,
            IsoClass::D,
            IsoClass::B,
            IsoClass::D,
        ];
        let stretch_m = 80.0;
        let n_stretches = 30;
        let roads: Vec<(IsoClass, Harmonics)> = (0..n_stretches)
            .map(|i| {
                let class = classes[i % classes.len()];
                let road =
                    Harmonics::with_w(class.gd_geometric_mean_m3(), w, 100.0, 700 + i as u64);
                (class, road)
            })
            .collect();
        let at = |x: f64| ((x / stretch_m) as usize).min(n_stretches - 1);
        let mut cls = SpatialClassifier::new(settings, 200.0).unwrap();
        let seconds = n_stretches as f64 * stretch_m / 12.0;
        let out = run(
            &mut cls,
            &|x| roads[at(x)].1.at(x),
            &|_| 12.0,
            seconds,
            200.0,
        );
        // Scored from the second kilometre on, away from the changes' first 10 m.
        let scored: Vec<(IsoClass, &Roughness)> = out
            .iter()
            .filter(|(x, _)| *x > 1000.0 && x % stretch_m > 10.0)
            .map(|(x, r)| (roads[at(*x)].0, r))
            .collect();
        let right = scored.iter().filter(|(c, r)| r.class == Some(*c)).count();
        let n = scored.len() as f64;
        let w_err = scored
            .iter()
            .map(|(_, r)| (r.waviness - w).abs())
            .sum::<f64>()
            / n;
        let gd_err = scored
            .iter()
            .map(|(c, r)| (r.gd_n0_m3 / c.gd_geometric_mean_m3()).log(4.0).abs())
            .sum::<f64>()
            / n;
        (right as f64 / n, w_err, gd_err)
    }

    #[test]
    fn a_road_network_of_one_waviness_is_learnt_from_its_segments() {
        let learnt = SpatialClassifierSettings::default();
        // The drive's waviness held at 2: only the narrow part of its prior, scarcely moved.
        let held = SpatialClassifierSettings {
            waviness_other_share: 0.0,
            waviness_iso_sd: 0.001,
            ..learnt.clone()
        };
        for w in [1.6, 2.4] {
            let (acc, w_err, gd_err) = one_waviness_drive(&learnt, w);
            let (acc_held, w_err_held, gd_err_held) = one_waviness_drive(&held, w);
            eprintln!(
                "w {w}: learnt: accuracy {acc:.3}, w error {w_err:.3}, Gd error {gd_err:.3}; \
                 held at 2: {acc_held:.3}, {w_err_held:.3}, {gd_err_held:.3}"
            );
            assert!(acc > 0.97, "w {w}: accuracy {acc}");
            assert!(acc >= acc_held, "w {w}: {acc} vs {acc_held}");
            assert!(w_err < 0.6 * w_err_held, "w {w}: {w_err} vs {w_err_held}");
            assert!(
                gd_err < 0.7 * gd_err_held,
                "w {w}: {gd_err} vs {gd_err_held}"
            );
        }
    }

    #[test]
    fn the_drive_waviness_keeps_iso_two_under_a_small_tilt_and_learns_another_road() {
        let s = SpatialClassifierSettings::default();
        let mut rng = Rng::new(9);
        let mut drive = |centre: f64, spread: f64| {
            let mut l = LearntWaviness::new(&s);
            for i in 0..40 {
                let w = centre + spread * (rng.uniform() * 2.0 - 1.0) * 3f64.sqrt();
                let noise = 0.1 * (rng.uniform() * 2.0 - 1.0) * 3f64.sqrt();
                l.learn(&s, w + noise, 0.01, 100.0 * (i + 1) as f64);
            }
            l
        };
        // 40 segments of 100 m, each fit off by ±0.1 (uniform, its stated variance 0.01).
        // ISO roads: 2, and a spread learnt below the starting 0.15.
        let iso = drive(2.0, 0.0);
        let tilted = drive(1.95, 0.0);
        let other = drive(1.6, 0.15);
        for (name, l) in [("iso", &iso), ("tilted", &tilted), ("other", &other)] {
            eprintln!(
                "{name}: mean {:.3}, spread {:.3}",
                l.drive_mean,
                l.spread2.sqrt()
            );
        }
        assert!((iso.drive_mean - 2.0).abs() < 0.03, "{}", iso.drive_mean);
        assert!(iso.spread2.sqrt() < 0.13, "{}", iso.spread2.sqrt());
        // A small common tilt (a calibration error's) is mostly not taken as the road's.
        assert!(tilted.drive_mean > 1.965, "{}", tilted.drive_mean);
        // Another road network is learnt, its stretch-to-stretch spread too.
        assert!((other.drive_mean - 1.6).abs() < 0.1, "{}", other.drive_mean);
        assert!(
            (other.spread2.sqrt() - 0.15).abs() < 0.06,
            "{}",
            other.spread2.sqrt()
        );
        let (mean, inv_var) = other.prior();
        assert!(mean.is_finite() && inv_var.is_finite() && inv_var > 0.0);
        // Onto roads of another waviness: the residuals widen the spread within a few
        // segments, so the new roads' w stays within 1.6 prior standard deviations, and as the
        // old evidence fades the drive's waviness moves to theirs (2 km: most of the way).
        let mut moved = other;
        for i in 0..20 {
            let noise = 0.1 * (rng.uniform() * 2.0 - 1.0) * 3f64.sqrt();
            moved.learn(&s, 2.4 + noise, 0.01, 4000.0 + 100.0 * (i + 1) as f64);
            let (mean, inv_var) = moved.prior();
            let z = (2.4 - mean) * inv_var.sqrt();
            if i >= 3 {
                assert!(
                    z.abs() < 1.6,
                    "segment {i}: prior {mean} ± {}",
                    inv_var.sqrt().recip()
                );
            }
        }
        assert!(moved.drive_mean > 2.1, "{}", moved.drive_mean);
    }

    #[test]
    fn a_pothole_is_reported_and_does_not_move_the_class() {
        let class = IsoClass::B;
        let gd = class.gd_geometric_mean_m3();
        let road = Harmonics::new(gd, 400.0, 77);
        // 4 cm deep, 0.5 m long, flat bottom, at 150 m.
        let hole = |x: f64| pothole(x - 150.0);
        let settings = SpatialClassifierSettings::default();
        let mut with = SpatialClassifier::new(&settings, 200.0).unwrap();
        let mut without = SpatialClassifier::new(&settings, 200.0).unwrap();
        let a = run(&mut with, &|x| road.at(x) + hole(x), &|_| 10.0, 30.0, 200.0);
        let b = run(&mut without, &|x| road.at(x), &|_| 10.0, 30.0, 200.0);
        let events: Vec<(f64, RoadEvent)> = a
            .iter()
            .filter_map(|(x, r)| r.event.map(|e| (*x, e)))
            .collect();
        assert_eq!(events.len(), 1, "{events:?}");
        let (x, e) = events[0];
        assert_eq!(e.kind, FeatureKind::Pothole);
        assert!((e.distance_m - 150.0).abs() < 1.0, "{e:?}");
        assert!((x - e.distance_m).abs() < 0.5, "reported at {x}");
        assert!(e.height_m < -0.025 && e.height_m > -0.055, "{e:?}");
        assert!(e.length_m > 0.2 && e.length_m < 0.8, "{e:?}");
        assert!(b.iter().all(|(_, r)| r.event.is_none()));
        assert_road_kept(&a, &b, class, (140.0, 200.0), "pothole");
    }

    #[test]
    fn every_event_within_a_long_look_ahead_is_reported() {
        // Twelve 4 cm potholes 20 m apart from 100 m on, at 20 m/s: a 30 s look-ahead holds all
        // of them found before their samples are decided (it once kept four and lost the rest).
        let gd = IsoClass::B.gd_geometric_mean_m3();
        let road = Harmonics::new(gd, 600.0, 5);
        let holes = |x: f64| {
            if (100.0..340.0).contains(&x) {
                pothole((x - 100.0).rem_euclid(20.0))
            } else {
                0.0
            }
        };
        for settings in [
            SpatialClassifierSettings::default(),
            SpatialClassifierSettings::default().smoothed(),
        ] {
            let mut cls = SpatialClassifier::new(&settings, 200.0).unwrap();
            let out = run(&mut cls, &|x| road.at(x) + holes(x), &|_| 20.0, 25.0, 200.0);
            let found: Vec<f64> = out
                .iter()
                .filter_map(|(_, r)| r.event.map(|e| e.distance_m))
                .collect();
            assert_eq!(
                found.len(),
                12,
                "look-ahead {} s: {found:?}",
                settings.lookahead_s
            );
            for (i, x) in found.iter().enumerate() {
                let want = 100.0 + 20.0 * i as f64;
                assert!((x - want).abs() < 1.0, "{found:?}");
            }
        }
    }

    /// A pothole 4 cm deep and 0.5 m long with a flat bottom and raised-cosine edges of 7.5 cm,
    /// `s` m after its start.
    fn pothole(s: f64) -> f64 {
        if (0.0..=0.5).contains(&s) {
            let r = (s.min(0.5 - s) / 0.075).min(1.0);
            -0.04 * 0.5 * (1.0 - (std::f64::consts::PI * r).cos())
        } else {
            0.0
        }
    }

    /// The road around an event keeps its class (after the first 20 m) and, over `level_m`,
    /// (almost) the level read on the same road without it.
    fn assert_road_kept(
        with: &[(f64, Roughness)],
        without: &[(f64, Roughness)],
        class: IsoClass,
        level_m: (f64, f64),
        what: &str,
    ) {
        for ((x, ra), (_, rb)) in with.iter().zip(without) {
            if *x > 20.0 {
                assert_eq!(ra.class, Some(class), "{what} at {x}");
            }
            if *x > level_m.0 && *x < level_m.1 {
                let r = ra.gd_n0_m3 / rb.gd_n0_m3;
                assert!(
                    r > 0.8 && r < 1.25,
                    "{what} at {x}: {} vs {}",
                    ra.gd_n0_m3,
                    rb.gd_n0_m3
                );
            }
        }
    }

    #[test]
    fn a_speed_hump_is_reported_and_does_not_move_the_class() {
        let class = IsoClass::B;
        let gd = class.gd_geometric_mean_m3();
        let road = Harmonics::new(gd, 400.0, 77);
        // A 1 − cos hump 6 cm high and 3 m long at 150 m: smooth, so almost all of its slope
        // lies under the short-event octaves.
        let hump = |x: f64| {
            let s = x - 150.0;
            if (0.0..=3.0).contains(&s) {
                0.06 * 0.5 * (1.0 - (2.0 * std::f64::consts::PI * s / 3.0).cos())
            } else {
                0.0
            }
        };
        let on = SpatialClassifierSettings::default();
        let off = SpatialClassifierSettings {
            hump_max_m: 0.0,
            ..on.clone()
        };
        for speed in [4.0, 10.0] {
            let duration = 200.0 / speed;
            let mut with = SpatialClassifier::new(&on, 200.0).unwrap();
            let mut old = SpatialClassifier::new(&off, 200.0).unwrap();
            let mut without = SpatialClassifier::new(&on, 200.0).unwrap();
            let a = run(
                &mut with,
                &|x| road.at(x) + hump(x),
                &|_| speed,
                duration,
                200.0,
            );
            let c = run(
                &mut old,
                &|x| road.at(x) + hump(x),
                &|_| speed,
                duration,
                200.0,
            );
            let b = run(&mut without, &|x| road.at(x), &|_| speed, duration, 200.0);
            let events: Vec<RoadEvent> = a.iter().filter_map(|(_, r)| r.event).collect();
            assert_eq!(events.len(), 1, "{speed} m/s: {events:?}");
            let e = events[0];
            assert_eq!(e.kind, FeatureKind::Bump, "{speed} m/s: {e:?}");
            assert!((e.distance_m - 151.5).abs() < 2.0, "{speed} m/s: {e:?}");
            assert!(
                e.height_m > 0.04 && e.height_m < 0.075,
                "{speed} m/s: {e:?}"
            );
            assert!(e.length_m > 0.8 && e.length_m < 3.0, "{speed} m/s: {e:?}");
            // Without the hump test it is not reported (it is under the short-event octaves).
            assert!(c.iter().all(|(_, r)| r.event.is_none()), "{speed} m/s");
            assert!(b.iter().all(|(_, r)| r.event.is_none()), "{speed} m/s");
            let what = format!("hump at {speed} m/s");
            assert_road_kept(&a, &b, class, (140.0, f64::INFINITY), &what);
        }
    }

    #[test]
    fn a_rougher_road_is_not_held_as_a_hump() {
        // Two classes rougher from 100 m on, its long waves (under 1 cycle/m) 6 m before its
        // short ones, both joined without a step: the first outlying blocks are in the hump
        // octaves alone, as a hump's would be. The change is found as quickly as without the
        // hump test (held as a hump until the short waves came, it was found 9 m later), and
        // nothing is reported.
        let (smooth, rough) = (
            Harmonics::new(IsoClass::B.gd_geometric_mean_m3(), 300.0, 5),
            Harmonics::new(IsoClass::D.gd_geometric_mean_m3(), 300.0, 6),
        );
        let (smooth_long, smooth_short) = smooth.split_at(1.0);
        let (rough_long, rough_short) = rough.split_at(1.0);
        // Each part joined without a step in height.
        let joined = |x: f64, at: f64, before: &Harmonics, after: &Harmonics| {
            if x < at {
                before.at(x)
            } else {
                after.at(x) - after.at(at) + before.at(at)
            }
        };
        let road = |x: f64| {
            joined(x, 100.0, &smooth_long, &rough_long)
                + joined(x, 106.0, &smooth_short, &rough_short)
        };
        let on = SpatialClassifierSettings::default();
        let off = SpatialClassifierSettings {
            hump_max_m: 0.0,
            ..on.clone()
        };
        let first_d = |settings: &SpatialClassifierSettings| {
            let mut c = SpatialClassifier::new(settings, 200.0).unwrap();
            let out = run(&mut c, &road, &|_| 8.0, 25.0, 200.0);
            assert!(out.iter().all(|(_, r)| r.event.is_none()));
            out.iter()
                .find(|(x, r)| *x > 100.0 && r.class == Some(IsoClass::D))
                .map(|(x, _)| *x)
                .unwrap()
        };
        let (with, without) = (first_d(&on), first_d(&off));
        assert!(with < 112.0 && with <= without + 1.0, "{with} vs {without}");
    }

    #[test]
    fn corners_sharing_a_design_run_as_if_each_were_built_alone() {
        let fs = 200.0;
        for mode in [SpatialMode::SlopeEnergy, SpatialMode::Welch] {
            let settings = SpatialClassifierSettings {
                mode,
                ..SpatialClassifierSettings::default()
            };
            let design = Arc::new(SpatialDesign::new(&settings, fs).unwrap());
            let mut front = SpatialClassifier::from_design(Arc::clone(&design));
            let mut rear = SpatialClassifier::from_design(Arc::clone(&design));
            let mut alone = SpatialClassifier::new(&settings, fs).unwrap();
            // Two different roads interleaved on one design: neither sees the other's state.
            let (a, b) = (
                Harmonics::new(IsoClass::C.gd_geometric_mean_m3(), 300.0, 3),
                Harmonics::new(IsoClass::E.gd_geometric_mean_m3(), 300.0, 4),
            );
            let mut decided = 0;
            for k in 0..(30.0 * fs) as usize {
                let t = k as f64 / fs;
                let input = |h: &Harmonics| ClassifierInput {
                    t_s: t,
                    v_mps: 10.0,
                    road: RoadOutput {
                        z_r_hat_m: h.at(10.0 * t),
                        valid: true,
                    },
                };
                let out = front.step(&input(&a));
                rear.step(&input(&b));
                assert_eq!(out, alone.step(&input(&a)));
                decided += usize::from(out.is_some_and(|r| r.class.is_some()));
            }
            assert!(decided > 1000, "{mode:?}: {decided}");
            assert!(Arc::ptr_eq(front.design(), rear.design()));
        }
    }

    #[test]
    fn replay_is_bit_identical() {
        let road = Harmonics::with_w(IsoClass::C.gd_geometric_mean_m3(), 2.3, 300.0, 9);
        let go = || {
            let mut cls =
                SpatialClassifier::new(&SpatialClassifierSettings::default(), 200.0).unwrap();
            run(
                &mut cls,
                &|x| {
                    road.at(x)
                        + if (100.0..100.4).contains(&x) {
                            -0.03
                        } else {
                            0.0
                        }
                },
                &|t| 8.0 + 0.3 * t,
                25.0,
                200.0,
            )
        };
        let (a, b) = (go(), go());
        assert_eq!(a.len(), b.len());
        for ((xa, ra), (xb, rb)) in a.iter().zip(&b) {
            assert_eq!(xa.to_bits(), xb.to_bits());
            assert_eq!(ra.gd_n0_m3.to_bits(), rb.gd_n0_m3.to_bits());
            assert_eq!(ra.waviness.to_bits(), rb.waviness.to_bits());
            assert_eq!(ra.event, rb.event);
            assert_eq!(ra.class, rb.class);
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

    #[test]
    fn the_change_scan_skipping_bounded_splits_finds_every_splits_best() {
        // Random block levels with a step up or down somewhere (or none): the scan, which skips
        // the logarithms of splits whose bound cannot win, against every split's ratio.
        let mut cls = SpatialClassifier::new(&SpatialClassifierSettings::default(), 200.0).unwrap();
        let n_oct = cls.design.n_oct;
        let mut rng = Rng::new(7);
        let mut found_any = false;
        for trial in 0..300 {
            let n = 2 + (trial % (cls.design.hist_blocks - 1));
            let split = 1 + (rng.uniform() * (n - 1) as f64) as usize;
            let step = [1.0, 4.0, 0.25][trial % 3];
            let mut acc = ChangePrefix::default();
            cls.change_prefix[0] = acc;
            for i in 0..n {
                let level = if i >= split { step } else { 1.0 };
                for o in 0..n_oct {
                    let kb = 0.5 + rng.uniform();
                    let yb = kb * level * (0.5 + rng.uniform());
                    acc.k[o] += kb;
                    acc.y[o] += yb;
                    acc.k_all += kb;
                    acc.y_all += yb;
                }
                cls.change_prefix[i + 1] = acc;
            }
            cls.block_work.scan = ChangeScan {
                n,
                full: k_ln_g(acc.k_all, acc.y_all / acc.k_all),
                next_j: 1,
                ..ChangeScan::default()
            };
            cls.change_test_scan(n);
            let got = cls.block_work.scan;
            // Every split's ratio, as the scan computed it before it skipped any.
            let last = cls.change_prefix[n];
            let (mut best, mut best_j, mut evaluated) = (0.0, 0, 0);
            for j in 1..n {
                let p = &cls.change_prefix[j];
                let (k1, y1) = (p.k_all, p.y_all);
                let (mut k2, mut y2) = (last.k_all - k1, last.y_all - y1);
                let mut full = k_ln_g(last.k_all, last.y_all / last.k_all);
                if y2 / k2 < y1 / k1 {
                    let (mut ks, mut ys) = (0.0, 0.0);
                    for o in 0..n_oct {
                        let settled = &cls.change_prefix[(j + cls.design.change_skip[o]).min(n)];
                        ks += last.k[o] - settled.k[o];
                        ys += last.y[o] - settled.y[o];
                    }
                    if ks > 1e-12 {
                        (k2, y2) = (ks, ys);
                        full = k_ln_g(k1 + k2, (y1 + y2) / (k1 + k2));
                    }
                }
                if k2 <= 1e-12 {
                    continue;
                }
                evaluated += 1;
                let lr = 2.0 * (full - k_ln_g(k1, y1 / k1) - k_ln_g(k2, y2 / k2));
                if lr > best {
                    (best, best_j) = (lr, j);
                }
            }
            assert_eq!(
                (got.best.to_bits(), got.best_j),
                (best.to_bits(), best_j),
                "trial {trial}"
            );
            found_any |= evaluated > 0 && got.best > 0.0;
        }
        assert!(found_any);
    }

    #[test]
    fn pools_from_the_running_sums_are_the_summed_pools_through_changes_and_a_full_ring() {
        // Class changes every 120 m over 1.2 km (the ring holds 200 blocks), at changing
        // speed: every pool the fits ask for, read from the running sums where a chain holds
        // it, against the same pool summed block by block.
        let classes = [
            IsoClass::B,
            IsoClass::D,
            IsoClass::C,
            IsoClass::E,
            IsoClass::A,
        ];
        let roads: Vec<Harmonics> = classes
            .iter()
            .enumerate()
            .map(|(i, c)| Harmonics::new(c.gd_geometric_mean_m3(), 1500.0, 40 + i as u64))
            .collect();
        let road = |x: f64| roads[((x / 120.0) as usize) % roads.len()].at(x);
        let mut cls = SpatialClassifier::new(&SpatialClassifierSettings::default(), 200.0).unwrap();
        let (mut x, mut fast, mut checked, mut worst) = (0.0, 0, 0, 0.0f64);
        let mut changes = 0;
        let mut last_seg = 0;
        for k in 0..(1200.0 / 10.0 * 200.0) as usize {
            let t = k as f64 / 200.0;
            let v = 10.0 + 4.0 * (0.3 * t).sin();
            x += v / 200.0;
            let _ = cls.step(&road_input(t, v, road(x)));
            if cls.seg_start != last_seg && cls.seg_start > cls.oldest_abs() {
                changes += 1;
            }
            last_seg = cls.seg_start;
            let mut ranges = vec![(cls.seg_start, cls.n_blocks, cls.segments[0].x_start)];
            let (os, oe, ox) = cls.block_work.old;
            if oe > os {
                ranges.push((os, oe, ox));
            }
            for (start, end, x0) in ranges {
                let back = |n: usize| end.saturating_sub(n).max(start);
                for from in [start, back(75), back(200)] {
                    let summed = cls.pool_summed(from, end, x0);
                    checked += 1;
                    let Some(chained) = cls.chain_pool(from, end, x0) else {
                        continue;
                    };
                    fast += 1;
                    for o in 0..MAX_OCT {
                        for (a, b) in [(chained.k[o], summed.k[o]), (chained.t[o], summed.t[o])] {
                            assert!(a >= 0.0 && (a == 0.0) == (b == 0.0), "{a} against {b}");
                            if b > 0.0 {
                                worst = worst.max((a - b).abs() / b);
                            }
                        }
                    }
                }
            }
        }
        assert!(changes >= 5, "{changes} changes detected");
        assert!(worst < 1e-12, "running sums off by {worst:e} (relative)");
        assert!(
            fast as f64 > 0.99 * checked as f64,
            "{fast} of {checked} pools from the sums"
        );
    }

    /// Distance from a class change at `xc` to the start of the run of `after` decisions that
    /// follows it (negative when the run starts before the change), per seed, sorted.
    fn change_lags(
        before: IsoClass,
        after: IsoClass,
        v: f64,
        lookahead_s: f64,
        seeds: u64,
    ) -> Vec<f64> {
        let xc = 150.0;
        let settings = SpatialClassifierSettings {
            lookahead_s,
            ..Default::default()
        };
        let mut lags: Vec<f64> = (0..seeds)
            .map(|seed| {
                let a = Harmonics::new(before.gd_geometric_mean_m3(), 400.0, 100 + seed);
                let b = Harmonics::new(after.gd_geometric_mean_m3(), 400.0, 200 + seed);
                // A power-complementary cross-fade over 3 m, as the real-world suite's roads.
                let road = |x: f64| {
                    let u = ((x - xc) / 3.0 + 0.5).clamp(0.0, 1.0) * std::f64::consts::FRAC_PI_2;
                    a.at(x) * u.cos() + b.at(x) * u.sin()
                };
                let mut cls = SpatialClassifier::new(&settings, 200.0).unwrap();
                let out = run(&mut cls, &road, &|_| v, (xc + 30.0) / v, 200.0);
                let mut first = f64::INFINITY;
                for (x, r) in out.iter().rev() {
                    if *x < xc - 20.0 || r.class != Some(after) {
                        break;
                    }
                    first = *x;
                }
                first - xc
            })
            .collect();
        lags.sort_by(f64::total_cmp);
        lags
    }

    #[test]
    fn a_step_down_is_placed_at_the_change_not_after_the_filters_ringing() {
        // With a look-ahead long enough for the detection, what is left is where the split
        // lands. Leaving the ringing octaves out after a step down brought the median distance
        // from 2.1 m to 0.9 m on these roads (1 m blocks); a step up stays at 1.1 m.
        let median_abs = |l: &[f64]| {
            let mut a: Vec<f64> = l.iter().map(|d| d.abs()).collect();
            a.sort_by(f64::total_cmp);
            0.5 * (a[a.len() / 2 - 1] + a[a.len() / 2])
        };
        let down = change_lags(IsoClass::C, IsoClass::B, 10.0, 2.0, 16);
        let up = change_lags(IsoClass::B, IsoClass::C, 10.0, 2.0, 16);
        assert!(
            median_abs(&down) <= 1.5,
            "step down: median |lag| {} m",
            median_abs(&down)
        );
        assert!(
            median_abs(&up) <= 1.5,
            "step up: median |lag| {} m",
            median_abs(&up)
        );
    }
}
