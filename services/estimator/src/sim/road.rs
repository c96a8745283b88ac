//! Spatial road profiles: ISO 8608 random roads and the deterministic pieces (flat, bumps) the
//! scenarios need, as height over travelled distance.
//!
//! # Design
//! - **Generation** (ISO 8608, simplified spectrum Gd(n) = Gd(n0)·(n/n0)^-w, n0 = 0.1 cycles/m,
//!   w = 2): each ISO piece gets its own independent realisation by the sum of random-phase
//!   harmonics `h(x) = Σ √(2·Gd(n_i)·Δn)·cos(2π n_i x + φ_i)`, n_i = i/L, evaluated on a fine grid
//!   (default dx = 5 mm) in one inverse FFT (rustfft) of length N, L = N·dx. Only harmonics inside
//!   the band `lo ≤ n_i ≤ hi` are set, so the realisation has no mean and no content outside the
//!   band. N is a power of two with L ≥ max(piece extent, 1/lo), so the lowest band frequency
//!   always has at least one harmonic and a piece never repeats itself.
//! - **Amplitude level**: the spec stores each piece's Gd(n0) explicitly ([`RoadPiece::Iso`]), so
//!   a sidecar reproduces the road; [`RoadPiece::iso`] picks the class's geometric mean,
//!   [`RoadPiece::iso_with`] can draw it log-uniformly inside the class (A: 8–32e-6 m³, H:
//!   131072–524288e-6 m³, i.e. the ×/÷2 band around the geometric mean for the open classes).
//! - **Joins**: consecutive pieces are cross-faded over `transition_m` centred on the join. Two
//!   ISO pieces are independent random processes, so their weights are power-complementary
//!   (cos θ, sin θ: w1² + w2² = 1) and the variance stays that of the class through the fade.
//!   When either side is deterministic (flat, bump) the weights are amplitude-complementary
//!   (cos² θ, sin² θ: w1 + w2 = 1) so a constant level is kept exactly. The class switches at the
//!   join itself (the transition midpoint).
//! - **Evaluation**: [`Road::height_at`] interpolates the grid linearly (≥ 70 points per shortest
//!   wavelength at the defaults: error < 0.1 % of a band-edge harmonic); allocation-free.
//! - **Scale**: `height_scale` and `length_scale` map the full-size road onto a scale model
//!   (`VehicleConfig::road_scale`, 0.2 for the 1:5 rig car): `h_scaled(x) = hs · h(x / ls)`. Piece
//!   lengths, the band and dx are given in full-size metres.
//!
//! Distances outside `[0, length]` hold the end heights (and have no class).

use rustfft::FftPlanner;
use rustfft::num_complex::Complex64;
use serde::{Deserialize, Serialize};

use crate::error::{EstimatorError, Result, check_range};
use crate::iso8608::{DEFAULT_BAND_CYCLES_PER_M, IsoClass, N0_CYCLES_PER_M, WAVINESS};
use crate::pipeline::FeatureKind;
use crate::sim::rng::Rng;

/// Default grid step of the generated road, m (full-size).
pub const DEFAULT_DX_M: f64 = 0.005;
/// Default length of the cross-fade between consecutive pieces, m (full-size).
pub const DEFAULT_TRANSITION_M: f64 = 2.0;
/// Largest grid the generator accepts (≈ 400 MB of heights); longer roads need a larger dx.
pub const MAX_GRID_POINTS: usize = 50_000_000;
/// Minimum number of grid points per shortest wavelength (1/hi) that `validate` accepts.
pub const MIN_POINTS_PER_WAVELENGTH: f64 = 10.0;

/// How the Gd(n0) of an ISO piece is chosen inside its class.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum GdChoice {
    /// The class's geometric mean ([`IsoClass::gd_geometric_mean_m3`]).
    #[default]
    GeometricMean,
    /// Log-uniform inside the class (A and H bounded at ×/÷2 around their geometric mean).
    LogUniform,
}

/// The waviness an ISO piece may have (ISO 8608's simplified spectrum is 2).
pub const WAVINESS_RANGE: (f64, f64) = (1.0, 3.5);

fn default_waviness() -> f64 {
    WAVINESS
}

// Kept out of sidecars when it is the default, so drives made before waviness existed
// reproduce byte for byte.
#[allow(clippy::trivially_copy_pass_by_ref)]
fn is_default_waviness(w: &f64) -> bool {
    *w == WAVINESS
}

/// Bounds of the Gd(n0) range a piece of `class` may carry, m³ (finite for A and H too).
pub fn class_gd_range_m3(class: IsoClass) -> (f64, f64) {
    let g = class.gd_geometric_mean_m3();
    (g / 2.0, g * 2.0)
}

/// One piece of a spatial road, in full-size metres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum RoadPiece {
    /// An ISO 8608 random road of the given class.
    Iso {
        /// The class (the truth the classifier is scored against).
        class: IsoClass,
        /// Length of the piece, m.
        length_m: f64,
        /// Displacement PSD at n0, m³ (inside the class).
        gd_n0_m3: f64,
        /// Waviness w of Gd(n) = Gd(n0)·(n/n0)^-w (default 2, ISO 8608's simplified spectrum;
        /// real roads lie around 1.5–2.5).
        #[serde(
            default = "default_waviness",
            skip_serializing_if = "is_default_waviness"
        )]
        waviness: f64,
    },
    /// A perfectly flat road (height 0).
    Flat {
        /// Length of the piece, m.
        length_m: f64,
    },
    /// One 1−cos bump occupying the whole piece: h = height/2 · (1 − cos(2π s / length)).
    Bump {
        /// Length of the bump, m.
        length_m: f64,
        /// Peak height, m (negative for a pothole).
        height_m: f64,
    },
}

impl RoadPiece {
    /// An ISO piece at the class's geometric-mean Gd(n0).
    pub fn iso(class: IsoClass, length_m: f64) -> RoadPiece {
        RoadPiece::Iso {
            class,
            length_m,
            gd_n0_m3: class.gd_geometric_mean_m3(),
            waviness: WAVINESS,
        }
    }

    /// This piece with waviness `w` (no effect on non-ISO pieces).
    pub fn with_waviness(mut self, w: f64) -> RoadPiece {
        if let RoadPiece::Iso { waviness, .. } = &mut self {
            *waviness = w;
        }
        self
    }

    /// An ISO piece whose Gd(n0) is chosen by `choice` (drawing from `rng` for `LogUniform`).
    pub fn iso_with(class: IsoClass, length_m: f64, choice: GdChoice, rng: &mut Rng) -> RoadPiece {
        let gd_n0_m3 = match choice {
            GdChoice::GeometricMean => class.gd_geometric_mean_m3(),
            GdChoice::LogUniform => {
                let (lo, hi) = class_gd_range_m3(class);
                rng.uniform_range(lo.ln(), hi.ln()).exp()
            }
        };
        RoadPiece::Iso {
            class,
            length_m,
            gd_n0_m3,
            waviness: WAVINESS,
        }
    }

    /// Length of the piece, m (full-size).
    pub fn length_m(&self) -> f64 {
        match *self {
            RoadPiece::Iso { length_m, .. }
            | RoadPiece::Flat { length_m }
            | RoadPiece::Bump { length_m, .. } => length_m,
        }
    }

    /// The ISO class of the piece; `None` for non-ISO pieces.
    pub fn class(&self) -> Option<IsoClass> {
        match *self {
            RoadPiece::Iso { class, .. } => Some(class),
            _ => None,
        }
    }

    fn validate(&self) -> Result<()> {
        check_range("length_m", self.length_m(), 1e-3, 1e7, "1 mm .. 10000 km")?;
        match *self {
            RoadPiece::Iso {
                class,
                gd_n0_m3,
                waviness,
                ..
            } => {
                let (w_lo, w_hi) = WAVINESS_RANGE;
                check_range("waviness", waviness, w_lo, w_hi, "1 .. 3.5")?;
                let (lo, hi) = class_gd_range_m3(class);
                check_range(
                    "gd_n0_m3",
                    gd_n0_m3,
                    lo * (1.0 - 1e-9),
                    hi * (1.0 + 1e-9),
                    "inside the piece's class (×/÷2 around its geometric mean)",
                )?;
            }
            RoadPiece::Bump { height_m, .. } => {
                check_range("height_m", height_m, -10.0, 10.0, "-10 .. 10 m")?;
            }
            RoadPiece::Flat { .. } => {}
        }
        Ok(())
    }
}

/// A short event laid over the road (added to whatever piece lies under it), full-size metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoadFeature {
    /// Kind of event.
    pub kind: FeatureKind,
    /// Where the event starts, m from the road's start.
    pub at_m: f64,
    /// Its length along the road, m.
    pub length_m: f64,
    /// Peak height, m (negative for potholes and joints).
    pub height_m: f64,
}

impl RoadFeature {
    /// Height offset at `s` metres into the feature (0 outside it).
    fn height(&self, s: f64) -> f64 {
        if !(0.0..=self.length_m).contains(&s) {
            return 0.0;
        }
        let u = s / self.length_m;
        match self.kind {
            FeatureKind::Bump => 0.5 * self.height_m * (1.0 - (std::f64::consts::TAU * u).cos()),
            FeatureKind::Pothole | FeatureKind::Joint => {
                // Edges over 15 % of the length each side: a pothole is steep but not a step.
                let e = 0.15;
                let r = (u.min(1.0 - u) / e).min(1.0);
                self.height_m * 0.5 * (1.0 - (std::f64::consts::PI * r).cos())
            }
        }
    }

    fn validate(&self) -> Result<()> {
        check_range("events.at_m", self.at_m, 0.0, 1e7, "0 .. 10000 km")?;
        check_range(
            "events.length_m",
            self.length_m,
            1e-3,
            100.0,
            "1 mm .. 100 m",
        )?;
        check_range("events.height_m", self.height_m, -1.0, 1.0, "-1 .. 1 m")?;
        Ok(())
    }
}

/// Everything needed to generate (and regenerate bit-identically) a spatial road.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoadSpec {
    /// Seed of the random phases (piece i uses `Rng::stream(seed, i)`).
    pub seed: u64,
    /// The pieces in driving order.
    pub pieces: Vec<RoadPiece>,
    /// Spatial band of the ISO harmonics (lo, hi), cycles/m (full-size).
    pub band_cycles_per_m: (f64, f64),
    /// Grid step, m (full-size).
    pub dx_m: f64,
    /// Cross-fade length between consecutive pieces, m (full-size; 0 = hard switch).
    pub transition_m: f64,
    /// Factor on every height (1 = full size).
    pub height_scale: f64,
    /// Factor on every length (1 = full size).
    pub length_scale: f64,
    /// Short events laid over the pieces (potholes, bumps, joints), in driving order or not.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub events: Vec<RoadFeature>,
}

impl RoadSpec {
    /// A full-size road of `pieces` with the default band, grid and transition.
    pub fn new(seed: u64, pieces: Vec<RoadPiece>) -> RoadSpec {
        RoadSpec {
            seed,
            pieces,
            band_cycles_per_m: DEFAULT_BAND_CYCLES_PER_M,
            dx_m: DEFAULT_DX_M,
            transition_m: DEFAULT_TRANSITION_M,
            height_scale: 1.0,
            length_scale: 1.0,
            events: Vec::new(),
        }
    }

    /// This spec with `events` laid over it.
    pub fn with_events(mut self, events: Vec<RoadFeature>) -> RoadSpec {
        self.events = events;
        self
    }

    /// This spec with both heights and lengths scaled by `scale` (a geometric scale model).
    pub fn scaled(mut self, scale: f64) -> RoadSpec {
        self.height_scale = scale;
        self.length_scale = scale;
        self
    }

    /// Length of the full-size road, m (sum of the pieces).
    pub fn full_length_m(&self) -> f64 {
        self.pieces.iter().map(RoadPiece::length_m).sum()
    }

    /// Length of the road as driven (after `length_scale`), m.
    pub fn length_m(&self) -> f64 {
        self.full_length_m() * self.length_scale
    }

    /// Checks every setting; the error names the first bad field.
    pub fn validate(&self) -> Result<()> {
        if self.pieces.is_empty() {
            return Err(EstimatorError::OutOfRange {
                name: "pieces",
                value: 0.0,
                expected: "at least one road piece",
            });
        }
        let (lo, hi) = self.band_cycles_per_m;
        check_range("band_cycles_per_m.lo", lo, 1e-6, 1e3, "0 < lo < hi")?;
        check_range(
            "band_cycles_per_m.hi",
            hi,
            lo * (1.0 + 1e-9),
            1e3,
            "0 < lo < hi",
        )?;
        check_range(
            "dx_m",
            self.dx_m,
            1e-6,
            1.0 / (MIN_POINTS_PER_WAVELENGTH * hi),
            "0 < dx_m <= 1 / (10 · band hi)",
        )?;
        check_range("transition_m", self.transition_m, 0.0, 1e6, "0 .. 1000 km")?;
        check_range(
            "height_scale",
            self.height_scale,
            1e-6,
            1e6,
            "0 < height_scale",
        )?;
        check_range(
            "length_scale",
            self.length_scale,
            1e-6,
            1e6,
            "0 < length_scale",
        )?;
        for p in &self.pieces {
            p.validate()?;
            if p.length_m() < self.transition_m {
                return Err(EstimatorError::OutOfRange {
                    name: "transition_m",
                    value: self.transition_m,
                    expected: "no longer than the shortest piece (fades must not overlap)",
                });
            }
        }
        for e in &self.events {
            e.validate()?;
            if e.at_m + e.length_m > self.full_length_m() {
                return Err(EstimatorError::OutOfRange {
                    name: "events.at_m",
                    value: e.at_m,
                    expected: "an event that ends on the road (at_m + length_m <= road length)",
                });
            }
        }
        let points = self.full_length_m() / self.dx_m;
        if points.is_nan() || points >= MAX_GRID_POINTS as f64 {
            return Err(EstimatorError::OutOfRange {
                name: "dx_m",
                value: self.dx_m,
                expected: "road length / dx_m below 5e7 grid points (raise dx_m or shorten)",
            });
        }
        Ok(())
    }

    /// Validates and generates the road.
    pub fn build(&self) -> Result<Road> {
        Road::build(self)
    }
}

/// A generated spatial road: a height grid plus the piece layout (for the true class).
#[derive(Debug, Clone)]
pub struct Road {
    /// Heights at x_j = j·dx (full-size, unscaled).
    grid: Vec<f64>,
    dx_m: f64,
    /// Start of each piece, full-size m (ascending, first = 0).
    starts_m: Vec<f64>,
    classes: Vec<Option<IsoClass>>,
    events: Vec<RoadFeature>,
    full_length_m: f64,
    height_scale: f64,
    length_scale: f64,
}

/// Weights (outgoing, incoming) of a join at fade parameter `u` ∈ [0, 1].
fn join_weights(u: f64, both_random: bool) -> (f64, f64) {
    let theta = std::f64::consts::FRAC_PI_2 * u.clamp(0.0, 1.0);
    let (s, c) = theta.sin_cos();
    if both_random { (c, s) } else { (c * c, s * s) }
}

impl Road {
    /// Validates `spec` and generates its road.
    pub fn build(spec: &RoadSpec) -> Result<Road> {
        spec.validate()?;
        let dx = spec.dx_m;
        let full_length = spec.full_length_m();
        let n_grid = (full_length / dx).ceil() as usize + 1;
        let mut grid = vec![0.0; n_grid];
        let mut starts = Vec::with_capacity(spec.pieces.len());
        let mut acc = 0.0;
        for p in &spec.pieces {
            starts.push(acc);
            acc += p.length_m();
        }
        let half_t = spec.transition_m / 2.0;
        let n_pieces = spec.pieces.len();
        let mut planner = FftPlanner::<f64>::new();
        for (i, piece) in spec.pieces.iter().enumerate() {
            let start = starts[i];
            let end = start + piece.length_m();
            // Extent this piece contributes to: its own length plus half a fade each side.
            let a = if i == 0 { 0.0 } else { start - half_t };
            let b = if i + 1 == n_pieces {
                full_length
            } else {
                end + half_t
            };
            let j0 = ((a / dx).floor().max(0.0)) as usize;
            let j1 = ((b / dx).ceil() as usize).min(n_grid - 1);
            let prev_random = i > 0 && spec.pieces[i - 1].class().is_some();
            let next_random = i + 1 < n_pieces && spec.pieces[i + 1].class().is_some();
            let random = piece.class().is_some();
            let realisation: Option<Vec<f64>> = match *piece {
                RoadPiece::Iso {
                    gd_n0_m3, waviness, ..
                } => {
                    let mut rng = Rng::stream(spec.seed, i as u64);
                    Some(iso_realisation(
                        &mut planner,
                        gd_n0_m3,
                        waviness,
                        spec.band_cycles_per_m,
                        dx,
                        j1 - j0 + 1,
                        &mut rng,
                    ))
                }
                _ => None,
            };
            for j in j0..=j1 {
                let x = j as f64 * dx;
                let raw = match (piece, &realisation) {
                    (_, Some(r)) => r[j - j0],
                    (
                        RoadPiece::Bump {
                            length_m, height_m, ..
                        },
                        None,
                    ) if x >= start && x <= end => {
                        let s = (x - start) / length_m;
                        0.5 * height_m * (1.0 - (std::f64::consts::TAU * s).cos())
                    }
                    _ => 0.0,
                };
                let mut w = 1.0;
                if i > 0 {
                    let u = fade_u(x, start, spec.transition_m);
                    w *= join_weights(u, prev_random && random).1;
                }
                if i + 1 < n_pieces {
                    let u = fade_u(x, end, spec.transition_m);
                    w *= join_weights(u, random && next_random).0;
                }
                grid[j] += w * raw;
            }
        }
        for e in &spec.events {
            let j0 = (e.at_m / dx).floor().max(0.0) as usize;
            let j1 = (((e.at_m + e.length_m) / dx).ceil() as usize).min(n_grid - 1);
            for (j, g) in grid.iter_mut().enumerate().take(j1 + 1).skip(j0) {
                *g += e.height(j as f64 * dx - e.at_m);
            }
        }
        Ok(Road {
            grid,
            dx_m: dx,
            events: spec.events.clone(),
            starts_m: starts,
            classes: spec.pieces.iter().map(RoadPiece::class).collect(),
            full_length_m: full_length,
            height_scale: spec.height_scale,
            length_scale: spec.length_scale,
        })
    }

    /// Road height at driven distance `x_m`, m (linear interpolation of the grid; ends held).
    pub fn height_at(&self, x_m: f64) -> f64 {
        let xf = x_m / self.length_scale;
        let last = self.grid.len() - 1;
        let pos = xf / self.dx_m;
        if pos.is_nan() || pos <= 0.0 {
            // Also catches NaN: the start height is the safe answer.
            return self.height_scale * self.grid[0];
        }
        if pos >= last as f64 {
            return self.height_scale * self.grid[last];
        }
        let j = pos.floor() as usize;
        let frac = pos - j as f64;
        let j1 = (j + 1).min(last);
        self.height_scale * (self.grid[j] + frac * (self.grid[j1] - self.grid[j]))
    }

    /// ISO class of the piece under driven distance `x_m`; `None` on non-ISO pieces and off the
    /// road. Pieces switch at their join (the transition midpoint).
    pub fn class_at(&self, x_m: f64) -> Option<IsoClass> {
        let xf = x_m / self.length_scale;
        if !(xf >= 0.0 && xf <= self.full_length_m) {
            return None;
        }
        let idx = self
            .starts_m
            .partition_point(|&s| s <= xf)
            .saturating_sub(1);
        self.classes.get(idx).copied().flatten()
    }

    /// Length of the road as driven, m.
    pub fn length_m(&self) -> f64 {
        self.full_length_m * self.length_scale
    }

    /// The full-size height grid (unscaled), m, at [`Road::grid_dx_m`] spacing.
    pub fn grid(&self) -> &[f64] {
        &self.grid
    }

    /// Full-size grid step, m.
    pub fn grid_dx_m(&self) -> f64 {
        self.dx_m
    }

    /// The short events laid over the road, as driven (positions, lengths and heights scaled).
    pub fn events(&self) -> impl Iterator<Item = RoadFeature> + '_ {
        self.events.iter().map(|e| RoadFeature {
            at_m: e.at_m * self.length_scale,
            length_m: e.length_m * self.length_scale,
            height_m: e.height_m * self.height_scale,
            ..*e
        })
    }

    /// Start of each piece as driven, m.
    pub fn piece_starts_m(&self) -> impl Iterator<Item = f64> + '_ {
        self.starts_m.iter().map(|s| s * self.length_scale)
    }
}

/// Fade parameter of a join at `join` (0 before the fade, 1 after it).
fn fade_u(x: f64, join: f64, transition: f64) -> f64 {
    if transition <= 0.0 {
        return if x >= join { 1.0 } else { 0.0 };
    }
    (x - (join - transition / 2.0)) / transition
}

/// One ISO 8608 realisation of `n_points` grid points: Σ √(2·Gd(n_i)·Δn)·cos(2π n_i x + φ_i)
/// over the harmonics n_i = i/L inside the band, by one inverse FFT.
fn iso_realisation(
    planner: &mut FftPlanner<f64>,
    gd_n0_m3: f64,
    waviness: f64,
    (lo, hi): (f64, f64),
    dx: f64,
    n_points: usize,
    rng: &mut Rng,
) -> Vec<f64> {
    // L ≥ 1/lo so the band's lowest frequency has a harmonic; power of two for a fast FFT.
    let min_len = n_points.max((1.0 / (lo * dx)).ceil() as usize).max(2);
    let n = min_len.next_power_of_two();
    let dn = 1.0 / (n as f64 * dx);
    let mut spec = vec![Complex64::new(0.0, 0.0); n];
    let k_lo = ((lo / dn).ceil() as usize).max(1);
    let k_hi = ((hi / dn).floor() as usize).min(n / 2 - 1);
    for (k, bin) in spec.iter_mut().enumerate().take(k_hi + 1).skip(k_lo) {
        let nk = k as f64 * dn;
        let gd = gd_n0_m3 * (nk / N0_CYCLES_PER_M).powf(-waviness);
        let amp = (2.0 * gd * dn).sqrt();
        let phi = std::f64::consts::TAU * rng.uniform();
        // Only positive bins: Re Σ a e^{i(2πkj/N + φ)} = Σ a cos(2πkj/N + φ).
        *bin = Complex64::from_polar(amp, phi);
    }
    let fft = planner.plan_fft_inverse(n);
    fft.process(&mut spec);
    spec.iter().take(n_points).map(|c| c.re).collect()
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use rustfft::FftPlanner;

    /// Welch one-sided PSD (Hann, 50 % overlap) of a spatial signal: (frequencies, PSD m³).
    fn welch(x: &[f64], dx: f64, seg: usize) -> (Vec<f64>, Vec<f64>) {
        let mut planner = FftPlanner::<f64>::new();
        let fft = planner.plan_fft_forward(seg);
        let w: Vec<f64> = (0..seg)
            .map(|j| 0.5 - 0.5 * (std::f64::consts::TAU * j as f64 / seg as f64).cos())
            .collect();
        let u: f64 = w.iter().map(|v| v * v).sum();
        let mut acc = vec![0.0; seg / 2 + 1];
        let mut count = 0;
        let mut start = 0;
        while start + seg <= x.len() {
            let mut buf: Vec<Complex64> = (0..seg)
                .map(|j| Complex64::new(x[start + j] * w[j], 0.0))
                .collect();
            fft.process(&mut buf);
            for (k, a) in acc.iter_mut().enumerate() {
                *a += buf[k].norm_sqr();
            }
            count += 1;
            start += seg / 2;
        }
        let freqs = (0..=seg / 2)
            .map(|k| k as f64 / (seg as f64 * dx))
            .collect();
        let psd = acc
            .iter()
            .map(|a| 2.0 * a * dx / (u * count as f64))
            .collect();
        (freqs, psd)
    }

    #[test]
    fn generated_gd_lies_in_its_class_for_every_class() {
        for class in IsoClass::ALL {
            let spec = RoadSpec::new(
                100 + class.index() as u64,
                vec![RoadPiece::iso(class, 2000.0)],
            );
            let road = spec.build().unwrap();
            let (f, p) = welch(road.grid(), road.grid_dx_m(), 1 << 15);
            // Fit Gd(n0) with w = 2 fixed: mean of P(n)·(n/n0)² over the band's interior.
            let (mut s, mut m) = (0.0, 0);
            for (n, pv) in f.iter().zip(&p) {
                if *n >= 0.05 && *n <= 2.5 {
                    s += pv * (n / N0_CYCLES_PER_M).powi(2);
                    m += 1;
                }
            }
            let gd = s / m as f64;
            let g = class.gd_geometric_mean_m3();
            eprintln!("{class}: Gd(n0) estimate / geometric mean = {:.3}", gd / g);
            assert_eq!(IsoClass::classify_gd(gd), Some(class), "{class}: {gd}");
            assert!((gd / g - 1.0).abs() < 0.2, "{class}: {gd} vs {g}");
        }
    }

    #[test]
    fn log_uniform_stays_inside_the_class() {
        let mut rng = Rng::new(3);
        for class in IsoClass::ALL {
            for _ in 0..200 {
                let p = RoadPiece::iso_with(class, 10.0, GdChoice::LogUniform, &mut rng);
                let RoadPiece::Iso { gd_n0_m3, .. } = p else {
                    panic!()
                };
                assert_eq!(IsoClass::classify_gd(gd_n0_m3), Some(class));
                p.validate().unwrap();
            }
        }
    }

    #[test]
    fn joins_are_continuous_and_classes_switch_at_the_join() {
        let pieces = vec![
            RoadPiece::iso(IsoClass::A, 50.0),
            RoadPiece::iso(IsoClass::H, 50.0),
            RoadPiece::iso(IsoClass::B, 50.0),
            RoadPiece::Flat { length_m: 20.0 },
            RoadPiece::Bump {
                length_m: 2.0,
                height_m: 0.05,
            },
            RoadPiece::Flat { length_m: 20.0 },
        ];
        let spec = RoadSpec::new(9, pieces);
        let road = spec.build().unwrap();
        let g = road.grid();
        let dx = road.grid_dx_m();
        let step = |j: usize| (g[j + 1] - g[j]).abs();
        // Largest step inside the body of the H piece (away from its fades).
        let body = ((51.5 / dx) as usize..(98.5 / dx) as usize)
            .map(step)
            .fold(0.0, f64::max);
        let all = (0..g.len() - 1).map(step).fold(0.0, f64::max);
        assert!(all <= 2.0 * body, "max step {all} vs body {body}");
        // A hard switch would jump by the realisations' difference, typically ~0.5 m for H.
        let hard = RoadSpec {
            transition_m: 0.0,
            ..spec.clone()
        }
        .build()
        .unwrap();
        let hg = hard.grid();
        let hard_all = (0..hg.len() - 1)
            .map(|j| (hg[j + 1] - hg[j]).abs())
            .fold(0.0, f64::max);
        assert!(
            hard_all > 2.0 * body,
            "hard switch {hard_all} vs body {body}"
        );
        assert_eq!(road.class_at(49.99), Some(IsoClass::A));
        assert_eq!(road.class_at(50.01), Some(IsoClass::H));
        assert_eq!(road.class_at(155.0), None);
        assert_eq!(road.class_at(-1.0), None);
        assert_eq!(road.class_at(1e6), None);
        // The bump is intact at its crest and flat pieces are flat away from fades.
        assert!((road.height_at(171.0) - 0.05).abs() < 1e-6);
        assert!(road.height_at(165.0).abs() < 1e-15);
        assert!(road.height_at(f64::NAN).is_finite());
    }

    #[test]
    fn power_complementary_fade_keeps_the_variance() {
        // Many realisations of A→A joins: the variance in the fade equals the body's.
        let (mut var_mid, mut var_body) = (0.0, 0.0);
        let n = 200;
        for seed in 0..n {
            let spec = RoadSpec {
                transition_m: 10.0,
                ..RoadSpec::new(seed, vec![RoadPiece::iso(IsoClass::C, 60.0); 2])
            };
            let road = spec.build().unwrap();
            var_mid += road.height_at(60.0).powi(2);
            var_body += road.height_at(30.0).powi(2);
        }
        let r = var_mid / var_body;
        assert!(r > 0.7 && r < 1.4, "variance ratio {r}");
    }

    #[test]
    fn scaling_and_determinism() {
        let spec = RoadSpec::new(5, vec![RoadPiece::iso(IsoClass::D, 100.0)]);
        let a = spec.build().unwrap();
        let b = spec.build().unwrap();
        assert_eq!(a.grid(), b.grid());
        let c = RoadSpec::new(6, vec![RoadPiece::iso(IsoClass::D, 100.0)])
            .build()
            .unwrap();
        assert_ne!(a.grid(), c.grid());
        let s = spec.clone().scaled(0.2).build().unwrap();
        assert!((s.length_m() - 20.0).abs() < 1e-12);
        for x in [0.3, 7.7, 13.1] {
            assert!((s.height_at(x) - 0.2 * a.height_at(x / 0.2)).abs() < 1e-15);
        }
        assert_eq!(s.class_at(19.0), Some(IsoClass::D));
        assert_eq!(s.class_at(21.0), None);
    }

    #[test]
    fn validation_names_the_field() {
        let ok = RoadSpec::new(1, vec![RoadPiece::iso(IsoClass::A, 10.0)]);
        let name = |s: RoadSpec| match s.validate() {
            Err(EstimatorError::OutOfRange { name, .. }) => name,
            other => panic!("{other:?}"),
        };
        assert_eq!(
            name(RoadSpec {
                band_cycles_per_m: (0.5, 0.1),
                ..ok.clone()
            }),
            "band_cycles_per_m.hi"
        );
        assert_eq!(
            name(RoadSpec {
                band_cycles_per_m: (0.0, 0.1),
                ..ok.clone()
            }),
            "band_cycles_per_m.lo"
        );
        assert_eq!(
            name(RoadSpec {
                dx_m: 0.1,
                ..ok.clone()
            }),
            "dx_m"
        );
        assert_eq!(
            name(RoadSpec::new(1, vec![RoadPiece::Flat { length_m: 0.0 }])),
            "length_m"
        );
        assert_eq!(name(RoadSpec::new(1, vec![])), "pieces");
        assert_eq!(
            name(RoadSpec::new(
                1,
                vec![RoadPiece::Iso {
                    class: IsoClass::B,
                    length_m: 5.0,
                    gd_n0_m3: 1.0,
                    waviness: 2.0,
                }]
            )),
            "gd_n0_m3"
        );
        assert_eq!(
            name(RoadSpec::new(1, vec![RoadPiece::Flat { length_m: 1.0 }])),
            "transition_m"
        );
        assert_eq!(
            name(RoadSpec {
                dx_m: 1e-6,
                ..RoadSpec::new(1, vec![RoadPiece::Flat { length_m: 1e5 }])
            }),
            "dx_m"
        );
        ok.validate().unwrap();
    }
}
