//! An independent road generator for the real-world robustness suite: ISO 8608 roads with any
//! waviness, Gd(n0) anywhere inside a class, and short events (potholes, speed bumps, expansion
//! joints) at known places; plus the random speed profiles the suite drives them at.
//!
//! Separate code from the simulator's [`RoadSpec`](crate::sim::RoadSpec) on purpose: the suite
//! judges the estimator on roads it was not developed against.
//!
//! # Generation
//! - Spectrum (ISO 8608, general form): Gd(n) = Gd(n0)·(n/n0)^-w, n0 = 0.1 cycles/m, with a
//!   per-stretch level Gd(n0) and waviness w, inside the band [lo, hi] cycles/m.
//! - Each stretch gets its own realisation of a **Gaussian** process, not a random-phase
//!   multisine: the spectral coefficients are circular complex normal, X_k = √(Gd(n_k)·Δn)·(g1 +
//!   i g2), so |X_k|² is exponential with mean 2·Gd(n_k)·Δn (as on a measured road, where the
//!   periodogram scatters), and h(x) = Re Σ X_k e^{i2π n_k x} is synthesised by one inverse FFT
//!   on a grid of step dx, length N·dx ≥ max(stretch extent, 1/lo) (N a power of two).
//! - Joins: neighbouring realisations are cross-faded over `join_m` centred on the boundary with
//!   power-complementary weights (cos, sin), so the variance does not dip at a join. The true
//!   class, Gd(n0) and w switch at the boundary itself.
//! - Events are added to the random road at known places (truth: [`RoughRoad::event_at`]); they
//!   do not change the class truth of the road around them (a pothole in a class-B road is a
//!   class-B road with a pothole).
//! - Hills ([`Hills`], optional): a vertical alignment of straight grades joined by parabolic
//!   vertical curves, added to the heights; its own random stream, so switching it on moves no
//!   other draw. It holds no power in the ISO band worth counting and no class truth.
//! - Scale models: `height_scale`, `length_scale` map the full-size road onto a rig car
//!   (`VehicleConfig::road_scale`): h_driven(x) = hs·h(x/ls). Spec lengths are full-size metres.
//!
//! Heights are read by linear interpolation of the grid ([`RoughRoad::height_at`]),
//! allocation-free; ends are held, and off the road there is no class.

use rustfft::FftPlanner;
use rustfft::num_complex::Complex64;
use serde::{Deserialize, Serialize};

use crate::error::{EstimatorError, Result, check_range, check_speed};
use crate::iso8608::{DEFAULT_BAND_CYCLES_PER_M, IsoClass, N0_CYCLES_PER_M};
use crate::sim::quarter_car::RoadInput;
use crate::sim::rng::Rng;
use crate::sim::speed::SpeedProfile;

/// Default grid step, m (full-size): ≥ 70 points per shortest ISO wavelength, 60 per 0.3 m pothole.
pub const DEFAULT_DX_M: f64 = 0.005;
/// Accepted waviness exponents, above and below n0 alike (wider than ISO roads' 1.5–2.5, so a
/// suite can go past them).
const WAVINESS_LIMITS: (f64, f64) = (0.5, 4.0);
/// Default cross-fade length between stretches, m (full-size).
pub const DEFAULT_JOIN_M: f64 = 3.0;
/// Largest grid accepted, points (≈ 320 MB of heights).
pub const MAX_GRID_POINTS: usize = 40_000_000;

/// One stretch of road with its own roughness (the truth the suite scores against).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stretch {
    /// The ISO class of the stretch.
    pub class: IsoClass,
    /// Length, full-size m.
    pub length_m: f64,
    /// Displacement PSD at n0, m³ (inside the class for a class-consistent road).
    pub gd_n0_m3: f64,
    /// Waviness exponent w of Gd(n) = Gd(n0)·(n/n0)^-w.
    pub waviness: f64,
}

/// What kind of short event sits on the road.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    /// A hole with steep edges and a flat bottom (`height_m` < 0 = its depth).
    Pothole,
    /// A 1−cos hump (`height_m` > 0).
    SpeedBump,
    /// A narrow gap across the lane (`height_m` < 0), a few cm wide.
    ExpansionJoint,
}

impl EventKind {
    /// Lower-case name, for tables.
    pub fn name(self) -> &'static str {
        match self {
            EventKind::Pothole => "pothole",
            EventKind::SpeedBump => "speed bump",
            EventKind::ExpansionJoint => "expansion joint",
        }
    }
}

/// A short event at a known place.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoadEvent {
    /// Kind of event.
    pub kind: EventKind,
    /// Where it starts, full-size m from the road's start.
    pub start_m: f64,
    /// Its length along the road, full-size m.
    pub length_m: f64,
    /// Peak height added to the road, full-size m (negative: a depth).
    pub height_m: f64,
}

impl RoadEvent {
    /// Height the event adds at `s` metres after its start (0 outside).
    fn profile(&self, s: f64) -> f64 {
        if !(0.0..=self.length_m).contains(&s) {
            return 0.0;
        }
        let tau = std::f64::consts::TAU;
        match self.kind {
            EventKind::SpeedBump => 0.5 * self.height_m * (1.0 - (tau * s / self.length_m).cos()),
            EventKind::Pothole | EventKind::ExpansionJoint => {
                // Flat bottom, raised-cosine edges: a broken edge is steep but not a cliff.
                let edge = (0.25 * self.length_m).min(0.05);
                let u = (s.min(self.length_m - s) / edge).min(1.0);
                self.height_m * 0.5 * (1.0 - (std::f64::consts::PI * u).cos())
            }
        }
    }
}

/// Everything needed to regenerate one road bit for bit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoughRoadSpec {
    /// Seed of the realisations (stretch i uses stream i).
    pub seed: u64,
    /// Stretches in order from x = 0.
    pub stretches: Vec<Stretch>,
    /// Events (any order), full-size positions.
    pub events: Vec<RoadEvent>,
    /// Grid step, full-size m.
    pub dx_m: f64,
    /// Band of the random road (lo, hi), cycles/m.
    pub band_cycles_per_m: (f64, f64),
    /// Cross-fade length at each join, full-size m.
    pub join_m: f64,
    /// Factor on heights (1 = full size).
    pub height_scale: f64,
    /// Factor on lengths (1 = full size).
    pub length_scale: f64,
    /// Waviness below n0 on every stretch, when the spectrum has two slopes (measured roads
    /// often fall more steeply at long wavelengths, and ISO 8608's older form had w1 below and
    /// w2 above n0); `None` = each stretch's one `waviness` throughout. Gd(n0) stays at the
    /// break, so the class is unchanged.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub waviness_below_n0: Option<f64>,
    /// Local roughness that wanders about each stretch's level, as on a measured road (patches,
    /// repairs, wear): `None` = stationary stretches.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub patchiness: Option<Patchiness>,
    /// The road's vertical alignment, as a measured elevation profile holds it (grades joined
    /// by parabolic vertical curves): `None` = a level road.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hills: Option<Hills>,
    /// Spectral amplitudes drawn Gaussian (default: the periodogram scatters as a measured
    /// road's does) or fixed with random phases only (the harmonic superposition many road
    /// simulators use: every wave at its mean power).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub random_phase_only: bool,
}

/// A road's vertical alignment: straight grades, each drawn uniformly in ±`max_grade`, over
/// tangents of `tangent_m` length, joined by parabolic vertical curves of `curve_m_per_pct`
/// metres per per cent of grade change (a road designer's K value; 15 m/% suits 60–80 km/h).
/// Its wavelengths lie far below ISO 8608's band, so it does not change a stretch's class;
/// what it does is tilt the car and give its accelerometers the curves' v²·ΔG/L.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Hills {
    /// Largest grade, fraction (0.06 = 6 %).
    pub max_grade: f64,
    /// Range of the tangents' lengths (lo, hi), full-size m.
    pub tangent_m: (f64, f64),
    /// Vertical curve length per per cent of grade change, full-size m.
    pub curve_m_per_pct: f64,
}

impl Hills {
    /// Heights of the alignment on `n` grid points `dx` apart, drawn from `rng`.
    fn heights(&self, n: usize, dx: f64, rng: &mut Rng) -> Vec<f64> {
        // Grade breaks (position, grade after it) until the road is covered.
        let length = n as f64 * dx;
        let mut breaks = vec![(0.0, rng.uniform_range(-self.max_grade, self.max_grade))];
        let mut x = 0.0;
        while x < length {
            x += rng.uniform_range(self.tangent_m.0, self.tangent_m.1);
            breaks.push((x, rng.uniform_range(-self.max_grade, self.max_grade)));
        }
        // Each break's vertical curve (its middle, half its length, the grades before and
        // after): K per per cent of grade change, at most the shorter neighbouring tangent, so
        // curves never overlap.
        let curves: Vec<(f64, f64, f64, f64)> = (1..breaks.len())
            .map(|k| {
                let ((x0, before), (at, after)) = (breaks[k - 1], breaks[k]);
                let room = (at - x0).min(breaks.get(k + 1).map_or(f64::INFINITY, |b| b.0 - at));
                let change_pct = 100.0 * (after - before).abs();
                (
                    at,
                    0.5 * (self.curve_m_per_pct * change_pct).min(room),
                    before,
                    after,
                )
            })
            .collect();
        let mut heights = Vec::with_capacity(n);
        let (mut h, mut k) = (0.0, 0);
        for j in 0..n {
            let x = j as f64 * dx;
            while k + 1 < curves.len() && x > curves[k].0 + curves[k].1 {
                k += 1;
            }
            let (at, half, before, after) = curves[k];
            let share = ((x - (at - half)) / (2.0 * half).max(dx)).clamp(0.0, 1.0);
            heights.push(h);
            h += dx * (before + share * (after - before));
        }
        heights
    }
}

/// A slowly wandering local power: the random road's heights are multiplied by
/// a(x) = exp(σ g(x)/2 − σ²/4), g a unit Gaussian first-order (Ornstein–Uhlenbeck) process of
/// correlation length L along the road, so the mean of a² is 1 and every stretch keeps its
/// Gd(n0) on average while its local power is log-normal with sd σ (in ln power).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Patchiness {
    /// σ, standard deviation of the local ln power (0.5: a factor e^±0.5, ±0.36 class, at one
    /// sd).
    pub sd_ln_power: f64,
    /// L, correlation length of the local power, full-size m.
    pub length_m: f64,
}

impl RoughRoadSpec {
    /// A full-size road with the default grid, band and joins, no events.
    pub fn new(seed: u64, stretches: Vec<Stretch>) -> RoughRoadSpec {
        RoughRoadSpec {
            seed,
            stretches,
            events: Vec::new(),
            dx_m: DEFAULT_DX_M,
            band_cycles_per_m: DEFAULT_BAND_CYCLES_PER_M,
            join_m: DEFAULT_JOIN_M,
            height_scale: 1.0,
            length_scale: 1.0,
            waviness_below_n0: None,
            patchiness: None,
            hills: None,
            random_phase_only: false,
        }
    }

    /// Total length, full-size m.
    pub fn full_length_m(&self) -> f64 {
        self.stretches.iter().map(|s| s.length_m).sum()
    }

    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<()> {
        if self.stretches.is_empty() {
            return Err(EstimatorError::OutOfRange {
                name: "stretches",
                value: 0.0,
                expected: "at least one stretch",
            });
        }
        for s in &self.stretches {
            check_range("stretch.length_m", s.length_m, 1e-3, 1e7, "0.001 .. 1e7 m")?;
            check_range(
                "stretch.gd_n0_m3",
                s.gd_n0_m3,
                1e-12,
                10.0,
                "1e-12 .. 10 m³",
            )?;
            let (lo, hi) = WAVINESS_LIMITS;
            check_range("stretch.waviness", s.waviness, lo, hi, "0.5 .. 4")?;
        }
        if let Some(w) = self.waviness_below_n0 {
            let (lo, hi) = WAVINESS_LIMITS;
            check_range("waviness_below_n0", w, lo, hi, "0.5 .. 4")?;
        }
        if let Some(p) = self.patchiness {
            check_range("patchiness.sd_ln_power", p.sd_ln_power, 0.0, 3.0, "0 .. 3")?;
            check_range("patchiness.length_m", p.length_m, 0.1, 1e5, "0.1 .. 1e5 m")?;
        }
        if let Some(h) = self.hills {
            check_range("hills.max_grade", h.max_grade, 0.0, 0.3, "0 .. 0.3")?;
            check_range("hills.tangent_m.0", h.tangent_m.0, 1.0, 1e5, "1 .. 1e5 m")?;
            check_range(
                "hills.tangent_m.1",
                h.tangent_m.1,
                h.tangent_m.0,
                1e5,
                "tangent_m.0 .. 1e5 m",
            )?;
            check_range(
                "hills.curve_m_per_pct",
                h.curve_m_per_pct,
                0.0,
                1e3,
                "0 .. 1000 m/%",
            )?;
        }
        let (lo, hi) = self.band_cycles_per_m;
        check_range("band.lo", lo, 1e-4, 100.0, "1e-4 .. 100 cycles/m")?;
        check_range("band.hi", hi, lo * 1.0001, 100.0, "lo < hi <= 100 cycles/m")?;
        check_range(
            "dx_m",
            self.dx_m,
            1e-5,
            0.1 / hi,
            "> 0, at least 10 points per shortest wavelength 1/hi",
        )?;
        check_range("join_m", self.join_m, 0.0, 1e4, "0 .. 10 km")?;
        check_range(
            "height_scale",
            self.height_scale,
            1e-3,
            1e3,
            "0.001 .. 1000",
        )?;
        check_range(
            "length_scale",
            self.length_scale,
            1e-3,
            1e3,
            "0.001 .. 1000",
        )?;
        let length = self.full_length_m();
        if length / self.dx_m > MAX_GRID_POINTS as f64 {
            return Err(EstimatorError::OutOfRange {
                name: "dx_m",
                value: self.dx_m,
                expected: "a grid of at most 4e7 points: a larger step or a shorter road",
            });
        }
        for e in &self.events {
            check_range("event.start_m", e.start_m, 0.0, length, "on the road")?;
            check_range("event.length_m", e.length_m, 1e-3, 100.0, "0.001 .. 100 m")?;
            check_range("event.height_m", e.height_m, -1.0, 1.0, "-1 .. 1 m")?;
        }
        Ok(())
    }
}

/// A generated road: heights on a grid plus the stretch and event layout (the truth).
#[derive(Debug, Clone)]
pub struct RoughRoad {
    grid: Vec<f64>,
    dx_m: f64,
    /// Start of each stretch, full-size m.
    starts_m: Vec<f64>,
    stretches: Vec<Stretch>,
    /// Events sorted by start.
    events: Vec<RoadEvent>,
    full_length_m: f64,
    height_scale: f64,
    length_scale: f64,
}

/// One realisation of `stretch`'s Gd(n) = gd0·(n/n0)^-w on `len` points of `spec`'s grid,
/// in its band: Gaussian coefficients, or fixed amplitudes with random phases
/// (`random_phase_only`).
fn realisation(
    planner: &mut FftPlanner<f64>,
    stretch: &Stretch,
    spec: &RoughRoadSpec,
    len: usize,
    rng: &mut Rng,
) -> Vec<f64> {
    let ((lo, hi), dx) = (spec.band_cycles_per_m, spec.dx_m);
    let n_min = ((1.0 / lo) / dx).ceil() as usize;
    let n = len.max(n_min).max(2).next_power_of_two();
    let dn = 1.0 / (n as f64 * dx);
    let mut buf = vec![Complex64::new(0.0, 0.0); n];
    let k_lo = (lo / dn).ceil().max(1.0) as usize;
    let k_hi = ((hi / dn).floor() as usize).min(n / 2 - 1);
    for (k, bin) in buf.iter_mut().enumerate().take(k_hi + 1).skip(k_lo) {
        let nk = k as f64 * dn;
        let w = match spec.waviness_below_n0 {
            Some(w_low) if nk < N0_CYCLES_PER_M => w_low,
            _ => stretch.waviness,
        };
        let gd = stretch.gd_n0_m3 * (nk / N0_CYCLES_PER_M).powf(-w);
        // E|X|² = 2·Gd·Δn: the one-sided PSD's power in the bin, as a cosine's mean square ×2.
        let sigma = (gd * dn).sqrt();
        *bin = if spec.random_phase_only {
            Complex64::from_polar(
                std::f64::consts::SQRT_2 * sigma,
                std::f64::consts::TAU * rng.uniform(),
            )
        } else {
            Complex64::new(sigma * rng.gaussian(), sigma * rng.gaussian())
        };
    }
    planner.plan_fft_inverse(n).process(&mut buf);
    buf.truncate(len);
    buf.into_iter().map(|c| c.re).collect()
}

impl RoughRoad {
    /// Validates `spec` and generates its road.
    pub fn build(spec: &RoughRoadSpec) -> Result<RoughRoad> {
        spec.validate()?;
        let dx = spec.dx_m;
        let full = spec.full_length_m();
        let n_grid = (full / dx).ceil() as usize + 1;
        let mut grid = vec![0.0; n_grid];
        let mut starts = Vec::with_capacity(spec.stretches.len());
        let mut acc = 0.0;
        for s in &spec.stretches {
            starts.push(acc);
            acc += s.length_m;
        }
        let half = 0.5 * spec.join_m;
        let last = spec.stretches.len() - 1;
        let mut planner = FftPlanner::<f64>::new();
        for (i, stretch) in spec.stretches.iter().enumerate() {
            let (a, b) = (starts[i], starts[i] + stretch.length_m);
            let j0 = if i == 0 {
                0
            } else {
                ((a - half) / dx).floor().max(0.0) as usize
            };
            let j1 = if i == last {
                n_grid - 1
            } else {
                (((b + half) / dx).ceil() as usize).min(n_grid - 1)
            };
            let mut rng = Rng::stream(spec.seed, i as u64);
            let r = realisation(&mut planner, stretch, spec, j1 - j0 + 1, &mut rng);
            for (j, v) in (j0..=j1).zip(r) {
                let x = j as f64 * dx;
                let mut w = 1.0;
                if i > 0 {
                    w *= fade_in(x, a, spec.join_m);
                }
                if i < last {
                    w *= (1.0 - fade_in(x, b, spec.join_m).powi(2)).max(0.0).sqrt();
                }
                grid[j] += w * v;
            }
        }
        if let Some(p) = spec.patchiness {
            // Its own stream, past every stretch's: switching it on moves no other draw.
            let mut rng = Rng::stream(spec.seed, u64::MAX);
            let rho = (-dx / p.length_m).exp();
            let innovation = (1.0 - rho * rho).sqrt();
            let mut g = rng.gaussian();
            for h in grid.iter_mut() {
                *h *= (0.5 * p.sd_ln_power * g - 0.25 * p.sd_ln_power * p.sd_ln_power).exp();
                g = rho * g + innovation * rng.gaussian();
            }
        }
        if let Some(hills) = spec.hills {
            // Its own stream too.
            let mut rng = Rng::stream(spec.seed, u64::MAX - 1);
            for (g, h) in grid.iter_mut().zip(hills.heights(n_grid, dx, &mut rng)) {
                *g += h;
            }
        }
        let mut events = spec.events.clone();
        events.sort_by(|p, q| p.start_m.total_cmp(&q.start_m));
        for e in &events {
            let j0 = (e.start_m / dx).floor() as usize;
            let j1 = (((e.start_m + e.length_m) / dx).ceil() as usize).min(n_grid - 1);
            for (j, g) in grid.iter_mut().enumerate().take(j1 + 1).skip(j0) {
                *g += e.profile(j as f64 * dx - e.start_m);
            }
        }
        Ok(RoughRoad {
            grid,
            dx_m: dx,
            starts_m: starts,
            stretches: spec.stretches.clone(),
            events,
            full_length_m: full,
            height_scale: spec.height_scale,
            length_scale: spec.length_scale,
        })
    }

    /// Height at driven distance `x_m`, m (linear interpolation; ends held).
    pub fn height_at(&self, x_m: f64) -> f64 {
        let pos = x_m / self.length_scale / self.dx_m;
        let last = self.grid.len() - 1;
        let h = if pos.is_nan() || pos <= 0.0 {
            self.grid[0]
        } else if pos >= last as f64 {
            self.grid[last]
        } else {
            let j = pos.floor() as usize;
            let f = pos - j as f64;
            self.grid[j] + f * (self.grid[j + 1] - self.grid[j])
        };
        self.height_scale * h
    }

    /// The stretch under driven distance `x_m` (class, Gd(n0), w); `None` off the road.
    pub fn stretch_at(&self, x_m: f64) -> Option<&Stretch> {
        self.stretch_and_start_at(x_m).map(|(st, _)| st)
    }

    /// [`RoughRoad::stretch_at`] with where that stretch starts, full-size m.
    pub fn stretch_and_start_at(&self, x_m: f64) -> Option<(&Stretch, f64)> {
        let xf = x_m / self.length_scale;
        if !(xf >= 0.0 && xf <= self.full_length_m) {
            return None;
        }
        let i = self
            .starts_m
            .partition_point(|&s| s <= xf)
            .saturating_sub(1);
        Some((self.stretches.get(i)?, *self.starts_m.get(i)?))
    }

    /// The event under driven distance `x_m`, if any.
    pub fn event_at(&self, x_m: f64) -> Option<&RoadEvent> {
        let xf = x_m / self.length_scale;
        let i = self.events.partition_point(|e| e.start_m <= xf);
        // Events never overlap in the suite; the latest one started is the candidate.
        let e = self.events.get(i.checked_sub(1)?)?;
        (xf <= e.start_m + e.length_m).then_some(e)
    }

    /// The events, sorted by start (full-size positions).
    pub fn events(&self) -> &[RoadEvent] {
        &self.events
    }

    /// The stretches in order.
    pub fn stretches(&self) -> &[Stretch] {
        &self.stretches
    }

    /// Factor from full-size to driven lengths (the spec's `length_scale`).
    pub fn length_scale(&self) -> f64 {
        self.length_scale
    }

    /// Length as driven, m.
    pub fn length_m(&self) -> f64 {
        self.full_length_m * self.length_scale
    }

    /// Full-size height grid (unscaled), m, at [`RoughRoad::grid_dx_m`] spacing.
    pub fn grid(&self) -> &[f64] {
        &self.grid
    }

    /// Full-size grid step, m.
    pub fn grid_dx_m(&self) -> f64 {
        self.dx_m
    }
}

/// Incoming weight of a join at `join` (0 before the fade, 1 after; sin of a quarter turn).
fn fade_in(x: f64, join: f64, length: f64) -> f64 {
    if length <= 0.0 {
        return if x >= join { 1.0 } else { 0.0 };
    }
    let u = ((x - join) / length + 0.5).clamp(0.0, 1.0);
    (std::f64::consts::FRAC_PI_2 * u).sin()
}

/// A [`RoughRoad`] driven at a [`SpeedProfile`]: the simulator's [`RoadInput`].
#[derive(Debug, Clone)]
pub struct RoughDrive {
    /// The road.
    pub road: RoughRoad,
    /// The speed over time.
    pub speed: SpeedProfile,
}

impl RoughDrive {
    /// Driven distance at `t_s`, m.
    pub fn distance_at(&self, t_s: f64) -> f64 {
        self.speed.distance_at(t_s)
    }
}

impl RoadInput for RoughDrive {
    fn height_at(&self, t_s: f64) -> f64 {
        self.road.height_at(self.speed.distance_at(t_s))
    }
    fn speed_at(&self, t_s: f64) -> f64 {
        self.speed.speed_at(t_s)
    }
    fn class_at(&self, t_s: f64) -> Option<IsoClass> {
        self.road
            .stretch_at(self.speed.distance_at(t_s))
            .map(|s| s.class)
    }
}

/// Gd(n0) bounds a stretch of `class` is drawn from, m³: the class's ×/÷2 band around its
/// geometric mean (A and H, open in ISO 8608, bounded the same way).
pub fn class_band_m3(class: IsoClass) -> (f64, f64) {
    let g = class.gd_geometric_mean_m3();
    (0.5 * g, 2.0 * g)
}

/// Random drive speeds: holds of 4–15 s at speeds uniform in [v_min, v_max], joined by ramps of
/// 0.5..`accel_max` m/s², and `stops` full stops of 3–8 s (braking and pulling away at the ramp
/// rate) spread over the middle of the drive.
pub fn random_speed_profile(
    rng: &mut Rng,
    duration_s: f64,
    (v_min, v_max): (f64, f64),
    accel_max_mps2: f64,
    stops: usize,
) -> Result<SpeedProfile> {
    check_range("duration_s", duration_s, 1.0, 1e6, "1 s .. 1e6 s")?;
    check_speed("v_min", v_min)?;
    check_range("v_max", v_max, v_min, 100.0, "v_min .. 100 m/s")?;
    check_range(
        "accel_max_mps2",
        accel_max_mps2,
        0.5,
        10.0,
        "0.5 .. 10 m/s²",
    )?;
    let stop_times: Vec<f64> = (0..stops)
        .map(|i| duration_s * (i as f64 + rng.uniform_range(0.3, 0.7)) / stops as f64)
        .collect();
    let mut next_stop = 0;
    let mut v = rng.uniform_range(v_min, v_max);
    let mut t = 0.0;
    let mut pts = vec![(0.0, v)];
    while t < duration_s {
        t += rng.uniform_range(4.0, 15.0);
        pts.push((t, v));
        let a = rng.uniform_range(0.5, accel_max_mps2);
        if next_stop < stop_times.len() && t >= stop_times[next_stop] {
            next_stop += 1;
            t += v / a;
            pts.push((t, 0.0));
            t += rng.uniform_range(3.0, 8.0);
            pts.push((t, 0.0));
            v = rng.uniform_range(v_min, v_max);
            t += v / a;
        } else {
            let target = rng.uniform_range(v_min, v_max);
            t += (target - v).abs() / a;
            v = target;
        }
        pts.push((t, v));
    }
    SpeedProfile::new(pts)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    /// Hann-windowed one-sided periodogram of `h` (step dx): (n, Gd estimate) pairs.
    fn periodogram(h: &[f64], dx: f64) -> Vec<(f64, f64)> {
        let n = h.len();
        let w: Vec<f64> = (0..n)
            .map(|j| 0.5 - 0.5 * (std::f64::consts::TAU * j as f64 / n as f64).cos())
            .collect();
        let u: f64 = w.iter().map(|x| x * x).sum::<f64>() / n as f64;
        let mut buf: Vec<Complex64> = h
            .iter()
            .zip(&w)
            .map(|(x, w)| Complex64::new(x * w, 0.0))
            .collect();
        FftPlanner::new().plan_fft_forward(n).process(&mut buf);
        let dn = 1.0 / (n as f64 * dx);
        (1..n / 2)
            .map(|k| {
                let p = 2.0 * buf[k].norm_sqr() * dx / (n as f64 * u);
                (k as f64 * dn, p)
            })
            .collect()
    }

    /// Weighted least-squares line through log-binned averages over [lo, hi] (weights = lines
    /// per bin, so that sparse low-frequency bins do not dominate): (Gd(n0), w).
    fn fit(per: &[(f64, f64)], lo: f64, hi: f64) -> (f64, f64) {
        let bins = 40;
        let mut pts: Vec<(f64, f64, f64)> = Vec::new(); // (log n/n0, log mean P, weight)
        for b in 0..bins {
            let a = lo * (hi / lo).powf(b as f64 / bins as f64);
            let c = lo * (hi / lo).powf((b + 1) as f64 / bins as f64);
            let inside: Vec<&(f64, f64)> = per.iter().filter(|(n, _)| *n >= a && *n < c).collect();
            if inside.len() < 8 {
                continue;
            }
            let m = inside.len() as f64;
            let mean_p = inside.iter().map(|p| p.1).sum::<f64>() / m;
            let mean_logn = inside
                .iter()
                .map(|p| (p.0 / N0_CYCLES_PER_M).ln())
                .sum::<f64>()
                / m;
            pts.push((mean_logn, mean_p.ln(), m));
        }
        let sw: f64 = pts.iter().map(|p| p.2).sum();
        let sx = pts.iter().map(|p| p.2 * p.0).sum::<f64>() / sw;
        let sy = pts.iter().map(|p| p.2 * p.1).sum::<f64>() / sw;
        let sxy: f64 = pts.iter().map(|p| p.2 * (p.0 - sx) * (p.1 - sy)).sum();
        let sxx: f64 = pts.iter().map(|p| p.2 * (p.0 - sx).powi(2)).sum();
        let slope = sxy / sxx;
        ((sy - slope * sx).exp(), -slope)
    }

    fn one_stretch(class: IsoClass, gd: f64, w: f64, len: f64, seed: u64) -> RoughRoad {
        RoughRoad::build(&RoughRoadSpec::new(
            seed,
            vec![Stretch {
                class,
                length_m: len,
                gd_n0_m3: gd,
                waviness: w,
            }],
        ))
        .unwrap()
    }

    #[test]
    fn periodogram_slope_and_level_match_the_spec() {
        // 6 km per road, 3 seeds per (Gd, w); the first 2^20 points (5.2 km) fitted over
        // 0.05–2 cycles/m (inside the band, away from its edges). Tolerances: ±0.03 on w and
        // ±8 % on Gd(n0) (≈ 0.06 of a class), ~3 standard errors of the fit (measured: ≤ 0.01
        // and ≤ 3 %).
        for (gd, w) in [(40e-6, 1.5), (1e-3, 2.0), (5e-3, 2.5), (200e-6, 1.8)] {
            for seed in 1..=3 {
                let road = one_stretch(IsoClass::C, gd, w, 6000.0, seed);
                // A power-of-two span keeps the test FFT fast.
                let per = periodogram(&road.grid()[..1 << 20], road.grid_dx_m());
                let (g_fit, w_fit) = fit(&per, 0.05, 2.0);
                eprintln!("gd {gd:e} w {w}: fit gd {g_fit:e} w {w_fit:.3}");
                assert!((w_fit - w).abs() < 0.03, "w {w_fit} vs {w} (seed {seed})");
                assert!(
                    (g_fit / gd - 1.0).abs() < 0.12,
                    "Gd {g_fit} vs {gd} (seed {seed})"
                );
            }
        }
    }

    #[test]
    fn a_random_phase_road_has_the_spec_level_and_every_wave_at_its_mean_power() {
        // A grid of exactly 2^20 points is one period of the synthesis: its plain FFT returns
        // each wave's coefficient. Normalised by the spectrum, the Gaussian road's powers
        // scatter as an exponential (coefficient of variation 1), fixed amplitudes not at all.
        let n = 1usize << 20;
        let road_of = |random_phase_only: bool| {
            let mut spec = RoughRoadSpec::new(
                4,
                vec![Stretch {
                    class: IsoClass::C,
                    length_m: (n - 1) as f64 * DEFAULT_DX_M,
                    gd_n0_m3: 1e-3,
                    waviness: 2.0,
                }],
            );
            spec.random_phase_only = random_phase_only;
            RoughRoad::build(&spec).unwrap()
        };
        let spread_and_level = |road: &RoughRoad| {
            let mut buf: Vec<Complex64> = road.grid()[..n]
                .iter()
                .map(|&h| Complex64::new(h, 0.0))
                .collect();
            FftPlanner::new().plan_fft_forward(n).process(&mut buf);
            let dn = 1.0 / (n as f64 * DEFAULT_DX_M);
            let r: Vec<f64> = (1..n / 2)
                .map(|k| (k as f64 * dn, buf[k].norm_sqr()))
                .filter(|(nk, _)| (0.1..1.0).contains(nk))
                // |X_k|² = N²·Gd(n_k)·Δn/2 on average for a one-sided PSD Gd.
                .map(|(nk, p)| p * 2.0 / ((n * n) as f64 * dn) / (nk / N0_CYCLES_PER_M).powi(-2))
                .collect();
            let mean = r.iter().sum::<f64>() / r.len() as f64;
            let sd = (r.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / r.len() as f64).sqrt();
            (sd / mean, mean)
        };
        let (fixed, fixed_level) = spread_and_level(&road_of(true));
        let (scattered, level) = spread_and_level(&road_of(false));
        assert!((fixed_level / 1e-3 - 1.0).abs() < 0.01, "Gd {fixed_level}");
        assert!((level / 1e-3 - 1.0).abs() < 0.05, "Gd {level}");
        assert!(
            fixed < 1e-6 && (scattered - 1.0).abs() < 0.05,
            "{fixed} / {scattered}"
        );
    }

    #[test]
    fn a_two_slope_road_has_each_slope_on_its_side_of_n0_and_its_level_at_the_break() {
        let mut spec = RoughRoadSpec::new(
            4,
            vec![Stretch {
                class: IsoClass::C,
                length_m: 6000.0,
                gd_n0_m3: 256e-6,
                waviness: 1.7,
            }],
        );
        spec.waviness_below_n0 = Some(2.6);
        let road = RoughRoad::build(&spec).unwrap();
        let per = periodogram(&road.grid()[..1 << 20], road.grid_dx_m());
        let (g_hi, w_hi) = fit(&per, 0.15, 2.0);
        let (g_lo, w_lo) = fit(&per, 0.015, 0.08);
        eprintln!("above n0: gd {g_hi:e} w {w_hi:.3}; below: gd {g_lo:e} w {w_lo:.3}");
        assert!((w_hi - 1.7).abs() < 0.05, "w above n0 {w_hi}");
        assert!((w_lo - 2.6).abs() < 0.25, "w below n0 {w_lo}");
        assert!(
            (g_hi / 256e-6 - 1.0).abs() < 0.15,
            "Gd(n0) from above {g_hi}"
        );
        assert!(
            (g_lo / 256e-6 - 1.0).abs() < 0.5,
            "Gd(n0) from below {g_lo}"
        );
        spec.waviness_below_n0 = Some(9.0);
        assert!(matches!(
            RoughRoad::build(&spec),
            Err(EstimatorError::OutOfRange {
                name: "waviness_below_n0",
                ..
            })
        ));
    }

    #[test]
    fn a_log_uniform_draw_keeps_its_class_and_joins_keep_the_variance() {
        let mut rng = Rng::new(9);
        for c in IsoClass::ALL {
            let (lo, hi) = class_band_m3(c);
            for _ in 0..50 {
                let g = rng.uniform_range(lo.ln(), hi.ln()).exp();
                assert_eq!(IsoClass::classify_gd(g), Some(c));
            }
        }
        // Two equal stretches: the RMS over the 3 m fade equals the RMS away from it (power-
        // complementary weights), over many seeds. A band of short wavelengths only, so that a
        // 2 m window holds many independent lines and the comparison is tight.
        let st = Stretch {
            class: IsoClass::D,
            length_m: 100.0,
            gd_n0_m3: 1e-3,
            waviness: 2.0,
        };
        let (mut fade, mut away) = (0.0, 0.0);
        for seed in 0..100 {
            let mut spec = RoughRoadSpec::new(seed, vec![st, st]);
            spec.band_cycles_per_m = (0.5, 2.83);
            let road = RoughRoad::build(&spec).unwrap();
            let g = road.grid();
            let ms = |a: f64, b: f64| {
                let (j0, j1) = ((a / 0.005) as usize, (b / 0.005) as usize);
                g[j0..j1].iter().map(|x| x * x).sum::<f64>() / (j1 - j0) as f64
            };
            fade += ms(99.0, 101.0);
            away += ms(60.0, 62.0) + ms(140.0, 142.0);
        }
        let ratio = (fade / (away / 2.0)).sqrt();
        assert!((ratio - 1.0).abs() < 0.15, "RMS ratio at the join {ratio}");
    }

    #[test]
    fn a_patchy_road_keeps_its_level_on_average_and_wanders_locally() {
        // Slope power (0.1 m increments) per 10 m window, with and without patchiness, on the
        // same realisation: the mean stays, the windows' ln-power spread grows to about σ.
        let build = |patchy: bool| {
            let c = IsoClass::C;
            let mut spec = RoughRoadSpec::new(
                5,
                vec![Stretch {
                    class: c,
                    length_m: 4000.0,
                    gd_n0_m3: c.gd_geometric_mean_m3(),
                    waviness: 2.0,
                }],
            );
            spec.patchiness = patchy.then_some(Patchiness {
                sd_ln_power: 0.5,
                length_m: 10.0,
            });
            RoughRoad::build(&spec).unwrap()
        };
        let windows = |road: &RoughRoad| -> Vec<f64> {
            (0..400)
                .map(|w| {
                    let x0 = 10.0 * w as f64;
                    (0..100)
                        .map(|i| {
                            let x = x0 + 0.1 * i as f64;
                            (road.height_at(x + 0.1) - road.height_at(x)).powi(2)
                        })
                        .sum::<f64>()
                })
                .collect()
        };
        let spread = |p: &[f64]| {
            let l: Vec<f64> = p.iter().map(|x| x.ln()).collect();
            let m = l.iter().sum::<f64>() / l.len() as f64;
            (l.iter().map(|x| (x - m).powi(2)).sum::<f64>() / l.len() as f64).sqrt()
        };
        let (plain, patchy) = (windows(&build(false)), windows(&build(true)));
        let ratio = patchy.iter().sum::<f64>() / plain.iter().sum::<f64>();
        assert!(
            (ratio - 1.0).abs() < 0.15,
            "mean slope power ratio {ratio:.3}"
        );
        let (s0, s1) = (spread(&plain), spread(&patchy));
        assert!(
            s0 < 0.25 && s1 > 0.4,
            "ln-power spread {s0:.3} plain, {s1:.3} patchy"
        );
        let mut bad = RoughRoadSpec::new(1, build(false).stretches().to_vec());
        bad.patchiness = Some(Patchiness {
            sd_ln_power: -1.0,
            length_m: 10.0,
        });
        let err = RoughRoad::build(&bad).unwrap_err().to_string();
        assert!(err.contains("patchiness.sd_ln_power"), "{err}");
    }

    #[test]
    fn hills_hold_their_grades_and_leave_the_band_and_the_class_alone() {
        let flat = one_stretch(
            IsoClass::C,
            IsoClass::C.gd_geometric_mean_m3(),
            2.0,
            2000.0,
            5,
        );
        let mut spec = RoughRoadSpec::new(
            5,
            vec![Stretch {
                class: IsoClass::C,
                length_m: 2000.0,
                gd_n0_m3: IsoClass::C.gd_geometric_mean_m3(),
                waviness: 2.0,
            }],
        );
        spec.hills = Some(Hills {
            max_grade: 0.06,
            tangent_m: (150.0, 300.0),
            curve_m_per_pct: 10.0,
        });
        let hilly = RoughRoad::build(&spec).unwrap();
        let lift: Vec<f64> = (0..=2000)
            .map(|x| hilly.height_at(x as f64) - flat.height_at(x as f64))
            .collect();
        let steepest = lift
            .windows(2)
            .map(|p| (p[1] - p[0]).abs())
            .fold(0.0, f64::max);
        assert!(steepest <= 0.06 + 1e-9, "a grade of {steepest}");
        assert!(steepest > 0.02, "no hills: steepest grade {steepest}");
        assert_eq!(hilly.stretch_at(1000.0).unwrap().class, IsoClass::C);
        // Above 1/16 cycles/m the alignment adds under a hundredth of the road's power.
        let band_power = |h: &[f64]| {
            let per = periodogram(h, DEFAULT_DX_M);
            per.iter()
                .filter(|(n, _)| (1.0 / 16.0..2.5).contains(n))
                .map(|(_, p)| p)
                .sum::<f64>()
        };
        let n = (2000.0 / DEFAULT_DX_M) as usize;
        let on_grid = |r: &RoughRoad| -> Vec<f64> {
            (0..n)
                .map(|j| r.height_at(j as f64 * DEFAULT_DX_M))
                .collect()
        };
        let (hp, fp) = (band_power(&on_grid(&hilly)), band_power(&on_grid(&flat)));
        assert!((hp / fp - 1.0).abs() < 0.01, "band power {hp} against {fp}");
        let mut bad = spec.clone();
        bad.hills.as_mut().unwrap().max_grade = 0.5;
        assert!(RoughRoad::build(&bad).is_err());
    }

    #[test]
    fn events_sit_where_recorded_and_do_not_move_the_class() {
        let st = |c: IsoClass| Stretch {
            class: c,
            length_m: 100.0,
            gd_n0_m3: c.gd_geometric_mean_m3(),
            waviness: 2.0,
        };
        let mut spec = RoughRoadSpec::new(3, vec![st(IsoClass::A), st(IsoClass::B)]);
        let smooth = RoughRoad::build(&spec).unwrap();
        spec.events = vec![
            RoadEvent {
                kind: EventKind::Pothole,
                start_m: 40.0,
                length_m: 0.5,
                height_m: -0.04,
            },
            RoadEvent {
                kind: EventKind::SpeedBump,
                start_m: 150.0,
                length_m: 3.0,
                height_m: 0.07,
            },
        ];
        spec.height_scale = 0.2;
        spec.length_scale = 0.2;
        let road = RoughRoad::build(&spec).unwrap();
        // Driven positions are scaled by 0.2: the pothole is at 8.0–8.1 m driven.
        let diff = |x: f64| road.height_at(x) - 0.2 * smooth.height_at(x / 0.2);
        assert!((diff(8.05) + 0.2 * 0.04).abs() < 1e-9, "{}", diff(8.05));
        assert!(diff(7.9).abs() < 1e-12);
        assert!((diff(30.3) - 0.2 * 0.07).abs() < 1e-9);
        assert_eq!(
            road.event_at(8.05).map(|e| e.kind),
            Some(EventKind::Pothole)
        );
        assert_eq!(road.event_at(8.2), None);
        assert_eq!(
            road.event_at(30.3).map(|e| e.kind),
            Some(EventKind::SpeedBump)
        );
        assert_eq!(road.stretch_at(8.05).map(|s| s.class), Some(IsoClass::A));
        assert_eq!(road.stretch_at(30.3).map(|s| s.class), Some(IsoClass::B));
        assert_eq!(road.stretch_at(41.0), None);
        assert!((road.length_m() - 40.0).abs() < 1e-12);
    }

    #[test]
    fn bad_specs_are_refused_by_name_and_speeds_stay_in_range() {
        let name = |s: RoughRoadSpec| match RoughRoad::build(&s).unwrap_err() {
            EstimatorError::OutOfRange { name, .. } => name,
            other => panic!("{other:?}"),
        };
        let ok = Stretch {
            class: IsoClass::C,
            length_m: 50.0,
            gd_n0_m3: 256e-6,
            waviness: 2.0,
        };
        assert_eq!(name(RoughRoadSpec::new(1, vec![])), "stretches");
        let bad_w = Stretch {
            waviness: f64::NAN,
            ..ok
        };
        assert_eq!(name(RoughRoadSpec::new(1, vec![bad_w])), "stretch.waviness");
        let mut s = RoughRoadSpec::new(1, vec![ok]);
        s.dx_m = 0.1;
        assert_eq!(name(s), "dx_m");
        let mut rng = Rng::new(5);
        let p = random_speed_profile(&mut rng, 300.0, (10.0 / 3.6, 130.0 / 3.6), 2.0, 2).unwrap();
        let mut stopped = 0;
        for i in 0..3000 {
            let v = p.speed_at(i as f64 * 0.1);
            assert!((0.0..=130.0 / 3.6 + 1e-9).contains(&v), "{v}");
            if v == 0.0 {
                stopped += 1;
            }
        }
        assert!(
            stopped >= 60,
            "two stops of >= 3 s: {stopped} samples at rest"
        );
    }
}
