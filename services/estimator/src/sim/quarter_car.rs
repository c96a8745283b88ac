//! Quarter-car simulation: the two-mass model driven by a [`DriveRoad`], integrated by RK4.
//!
//! # Model (the independent simulator's, exactly)
//! ```text
//! m_s  z̈_s  = −k_s (z_s − z_us) − F_d
//! m_us z̈_us =  k_s (z_s − z_us) + F_d − k_t (z_us − z_r)
//! F_d = c(t) (ż_s − ż_us)                        (linear damper, the default)
//! F_d = g(v) c(t) v + F_c tanh(v / v_c),  v = ż_s − ż_us   (with a [`DamperModel`])
//! ```
//! Point-contact tyre, no tyre damping; positions are measured from the static
//! equilibrium (gravity drops out of a linear model). The drive starts at rest on the road:
//! z_s = z_us = z_r(0), zero velocities.
//!
//! # Numerics
//! - Classic RK4 at `internal_rate_hz` (default 1 kHz, an integer multiple of the output rate).
//!   The road is evaluated at each stage time (t, t + h/2, t + h; the two mid stages share one
//!   evaluation and the end value is reused as the next step's start), so the simulator is exact
//!   to RK4 order for any road and speed profile.
//! - The damping coefficient is held over each internal step at the value scheduled at the
//!   step's start (a digital damper command), so a switch at time T acts from the first step
//!   starting at or after T; a switch mid-step would otherwise break RK4's smoothness.
//! - Output samples are taken every `internal/sample` steps; z̈_s, z̈_us come from the equations
//!   of motion at the sample instant with the damping in effect from that instant.
//! - The internal step is checked against a bound on the system's spectral radius (RK4 is
//!   stable for h·|λ| ≲ 2.8); a state that still turns non-finite ends the stream and is
//!   reported as an error by [`simulate`]: no NaN is ever emitted.
//! - Sensor noise: independent white Gaussian per channel, each from its own
//!   `Rng::stream(noise_seed, channel)` (channels in [`NOISE_CHANNELS`] order), so enabling one
//!   channel's noise never shifts another's draws. The truth columns are never noisy.
//!
//! [`DriveSimulator`] is the streaming form (allocation-free [`DriveSimulator::next_sample`], for
//! a live acquisition service); [`simulate`] collects a whole [`Drive`].
//!
//! # Other roads, real dampers
//! The simulator drives any [`RoadInput`] (height, speed and true class over time), not only the
//! built-in [`DriveRoad`]: [`DriveSimulator::from_road`]. [`DriveSimulator::with_damper`] makes
//! the damper nonlinear (Coulomb friction smoothed by tanh, rebound/compression asymmetry); the
//! damper-force channel then carries the actual force, friction and asymmetry included, as a load
//! cell on a real strut would. Without a [`DamperModel`] the force is computed by exactly the
//! linear expression above, so existing drives stay bit-identical.

use serde::{Deserialize, Serialize};

use crate::drive::{Drive, DriveSample, Measurement};
use crate::error::{EstimatorError, Result, check_range};
use crate::iso8608::IsoClass;
use crate::sim::rng::Rng;
use crate::sim::scenario::ScenarioSpec;
use crate::sim::speed::DriveRoad;
use crate::vehicle::{QuarterCarParams, SensorNoise};

/// Below this speed the true class is `None` (standing or creeping: not scored), m/s.
pub const MIN_SCORED_SPEED_MPS: f64 = 1.0;
/// Noise stream numbers, in order: z_s, z_us, z_def, zdd_s, zdd_us, f_damper.
pub const NOISE_CHANNELS: [&str; 6] = ["z_s", "z_us", "z_def", "zdd_s", "zdd_us", "f_damper"];
/// Largest drive [`simulate`] collects in memory, samples (the streaming form has no limit).
pub const MAX_BATCH_SAMPLES: usize = 20_000_000;
/// RK4 stability margin: h times the spectral-radius bound must stay below this.
const RK4_MAX_H_RHO: f64 = 2.5;

/// Damper coefficient over time: levels (t_start_s, c_ns_per_m), each holding until the next.
///
/// Serialised as the list of `[t_start_s, c_ns_per_m]` pairs. Before the first start time the
/// first level applies.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "Vec<(f64, f64)>", into = "Vec<(f64, f64)>")]
pub struct DampingSchedule {
    levels: Vec<(f64, f64)>,
}

impl DampingSchedule {
    /// A validated schedule (start times finite, ≥ 0, non-decreasing; c in 0..=1e7 N·s/m).
    pub fn new(levels: Vec<(f64, f64)>) -> Result<DampingSchedule> {
        if levels.is_empty() {
            return Err(EstimatorError::OutOfRange {
                name: "damping.levels",
                value: 0.0,
                expected: "at least one (t_start_s, c_ns_per_m) level",
            });
        }
        let mut prev = 0.0;
        for &(t, c) in &levels {
            check_range(
                "damping.t_start_s",
                t,
                prev,
                1e9,
                "finite, >= 0, non-decreasing",
            )?;
            check_range("damping.c_ns_per_m", c, 0.0, 1e7, "0 .. 1e7 N·s/m")?;
            prev = t;
        }
        Ok(DampingSchedule { levels })
    }

    /// One constant level.
    pub fn constant(c_ns_per_m: f64) -> Result<DampingSchedule> {
        DampingSchedule::new(vec![(0.0, c_ns_per_m)])
    }

    /// The levels (t_start_s, c_ns_per_m).
    pub fn levels(&self) -> &[(f64, f64)] {
        &self.levels
    }

    /// Coefficient in effect at `t_s`, N·s/m.
    pub fn level_at(&self, t_s: f64) -> f64 {
        let i = self
            .levels
            .partition_point(|l| l.0 <= t_s)
            .saturating_sub(1);
        self.levels[i].1
    }

    /// Largest coefficient of the schedule, N·s/m.
    pub fn max_level(&self) -> f64 {
        self.levels.iter().map(|l| l.1).fold(0.0, f64::max)
    }
}

impl TryFrom<Vec<(f64, f64)>> for DampingSchedule {
    type Error = EstimatorError;
    fn try_from(levels: Vec<(f64, f64)>) -> Result<DampingSchedule> {
        DampingSchedule::new(levels)
    }
}

impl From<DampingSchedule> for Vec<(f64, f64)> {
    fn from(d: DampingSchedule) -> Vec<(f64, f64)> {
        d.levels
    }
}

/// A road as the tyre meets it in time: what the simulator needs from any road generator.
pub trait RoadInput {
    /// Road height under the tyre at time `t_s`, m.
    fn height_at(&self, t_s: f64) -> f64;
    /// Vehicle speed at `t_s`, m/s.
    fn speed_at(&self, t_s: f64) -> f64;
    /// True ISO class under the tyre at `t_s` (`None` = not an ISO road); speed not considered.
    fn class_at(&self, t_s: f64) -> Option<IsoClass>;
}

impl RoadInput for DriveRoad {
    fn height_at(&self, t_s: f64) -> f64 {
        DriveRoad::height_at(self, t_s)
    }
    fn speed_at(&self, t_s: f64) -> f64 {
        DriveRoad::speed_at(self, t_s)
    }
    fn class_at(&self, t_s: f64) -> Option<IsoClass> {
        DriveRoad::class_at(self, t_s)
    }
}

/// A real damper: Coulomb friction and rebound/compression asymmetry on top of the scheduled
/// coefficient c(t).
///
/// `F_d = g(v)·c(t)·v + F_c·tanh(v / v_c)` with v = ż_s − ż_us (positive = extension, rebound),
/// g = `rebound_factor` for v > 0 and `compression_factor` otherwise. The tanh keeps the force
/// smooth (RK4 needs a Lipschitz right-hand side; a sign function would chatter at v = 0).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DamperModel {
    /// Coulomb friction force F_c, N (≥ 0).
    pub friction_n: f64,
    /// Velocity v_c over which the friction builds up (tanh smoothing), m/s (> 0).
    pub friction_smoothing_mps: f64,
    /// Factor on c in rebound (extension, v > 0).
    pub rebound_factor: f64,
    /// Factor on c in compression (v ≤ 0).
    pub compression_factor: f64,
}

impl Default for DamperModel {
    /// The linear damper: no friction, symmetric.
    fn default() -> Self {
        DamperModel {
            friction_n: 0.0,
            friction_smoothing_mps: 0.01,
            rebound_factor: 1.0,
            compression_factor: 1.0,
        }
    }
}

impl DamperModel {
    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<()> {
        check_range("damper.friction_n", self.friction_n, 0.0, 1e5, "0 .. 1e5 N")?;
        check_range(
            "damper.friction_smoothing_mps",
            self.friction_smoothing_mps,
            1e-6,
            10.0,
            "1e-6 .. 10 m/s",
        )?;
        check_range(
            "damper.rebound_factor",
            self.rebound_factor,
            0.0,
            10.0,
            "0 .. 10",
        )?;
        check_range(
            "damper.compression_factor",
            self.compression_factor,
            0.0,
            10.0,
            "0 .. 10",
        )?;
        Ok(())
    }

    /// Damper force at coefficient `c` and relative velocity `v` = ż_s − ż_us, N.
    #[inline]
    pub fn force(&self, c: f64, v: f64) -> f64 {
        let g = if v > 0.0 {
            self.rebound_factor
        } else {
            self.compression_factor
        };
        g * c * v + self.friction_n * (v / self.friction_smoothing_mps).tanh()
    }

    /// Largest slope dF/dv at coefficient `c`, N·s/m (for the RK4 stability bound).
    fn max_slope(&self, c: f64) -> f64 {
        c * self.rebound_factor.max(self.compression_factor)
            + self.friction_n / self.friction_smoothing_mps
    }
}

/// How to sample and perturb a simulated drive.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimulationOptions {
    /// Output sample rate, Hz.
    pub sample_rate_hz: f64,
    /// RK4 rate, Hz (≥ 1 kHz, an integer multiple of `sample_rate_hz`).
    pub internal_rate_hz: f64,
    /// Sensor noise standard deviations per channel kind.
    pub noise: SensorNoise,
    /// Seed of the noise streams.
    pub noise_seed: u64,
}

impl Default for SimulationOptions {
    fn default() -> Self {
        SimulationOptions {
            sample_rate_hz: 200.0,
            internal_rate_hz: 1000.0,
            noise: SensorNoise::NONE,
            noise_seed: 0,
        }
    }
}

impl SimulationOptions {
    /// The default rates with `noise` on the sensors, its streams seeded by `noise_seed`.
    pub fn noisy(noise: SensorNoise, noise_seed: u64) -> Self {
        SimulationOptions {
            noise,
            noise_seed,
            ..SimulationOptions::default()
        }
    }

    /// Output at `sample_rate_hz`, the RK4 at the smallest integer multiple of it of at least
    /// 1 kHz, with `noise` on the sensors seeded by `noise_seed`.
    pub fn noisy_at(sample_rate_hz: f64, noise: SensorNoise, noise_seed: u64) -> Self {
        SimulationOptions {
            sample_rate_hz,
            internal_rate_hz: sample_rate_hz * (1000.0 / sample_rate_hz).ceil().max(1.0),
            noise,
            noise_seed,
        }
    }

    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<()> {
        check_range(
            "sample_rate_hz",
            self.sample_rate_hz,
            1.0,
            1e5,
            "1 .. 100000 Hz",
        )?;
        check_range(
            "internal_rate_hz",
            self.internal_rate_hz,
            1000.0_f64.max(self.sample_rate_hz),
            1e7,
            ">= 1 kHz and >= sample_rate_hz, <= 10 MHz",
        )?;
        let ratio = self.internal_rate_hz / self.sample_rate_hz;
        if (ratio - ratio.round()).abs() > 1e-9 * ratio {
            return Err(EstimatorError::OutOfRange {
                name: "internal_rate_hz",
                value: self.internal_rate_hz,
                expected: "an integer multiple of sample_rate_hz",
            });
        }
        self.noise.validate()
    }

    fn steps_per_sample(&self) -> usize {
        (self.internal_rate_hz / self.sample_rate_hz).round() as usize
    }
}

/// Immutable coefficients of the two-mass model.
#[derive(Debug, Clone, Copy)]
struct Plant {
    m_s: f64,
    m_us: f64,
    k_s: f64,
    k_t: f64,
    /// `None`: the linear damper F_d = c·v.
    damper: Option<DamperModel>,
}

impl Plant {
    /// Accelerations (z̈_s, z̈_us) and damper force for state x = [z_s, ż_s, z_us, ż_us].
    #[inline]
    fn accel(&self, x: &[f64; 4], z_r: f64, c: f64) -> (f64, f64, f64) {
        let f_d = match &self.damper {
            None => c * (x[1] - x[3]),
            Some(d) => d.force(c, x[1] - x[3]),
        };
        let f_s = self.k_s * (x[0] - x[2]);
        let a_s = (-f_s - f_d) / self.m_s;
        let a_us = (f_s + f_d - self.k_t * (x[2] - z_r)) / self.m_us;
        (a_s, a_us, f_d)
    }

    #[inline]
    fn deriv(&self, x: &[f64; 4], z_r: f64, c: f64) -> [f64; 4] {
        let (a_s, a_us, _) = self.accel(x, z_r, c);
        [x[1], a_s, x[3], a_us]
    }

    /// Upper bound on the spectral radius of the linear system at damping `c`, 1/s.
    fn spectral_radius_bound(&self, c: f64) -> f64 {
        // ‖·‖∞-style bound: stiffness part ≤ sqrt of the largest row sum of M⁻¹K, damping part
        // ≤ the largest row sum of M⁻¹C (a nonlinear damper: its steepest slope).
        let c = self.damper.map_or(c, |d| d.max_slope(c));
        let stiff = ((self.k_s + self.k_t) / self.m_us + self.k_s / self.m_s).sqrt();
        let damp = c * (1.0 / self.m_s + 1.0 / self.m_us);
        stiff + damp
    }
}

#[inline]
fn axpy(x: &[f64; 4], a: f64, k: &[f64; 4]) -> [f64; 4] {
    [
        x[0] + a * k[0],
        x[1] + a * k[1],
        x[2] + a * k[2],
        x[3] + a * k[3],
    ]
}

/// Streaming quarter-car simulator: one [`DriveSample`] per call, allocation-free.
///
/// Generic over the road (any [`RoadInput`]); the default is the built-in [`DriveRoad`].
#[derive(Debug, Clone)]
pub struct DriveSimulator<R = DriveRoad> {
    road: R,
    damping: DampingSchedule,
    plant: Plant,
    internal_rate_hz: f64,
    sample_rate_hz: f64,
    steps_per_sample: usize,
    n_samples: usize,
    next_index: usize,
    step: u64,
    /// [z_s, ż_s, z_us, ż_us].
    x: [f64; 4],
    /// Road height at the current step time.
    z_r_now: f64,
    c_override: Option<f64>,
    noise: SensorNoise,
    rngs: [Rng; 6],
    failed: bool,
}

impl DriveSimulator {
    /// A simulator for the drive described by `spec` (builds its road once, here).
    pub fn new(
        spec: &ScenarioSpec,
        params: &QuarterCarParams,
        opts: &SimulationOptions,
    ) -> Result<DriveSimulator> {
        spec.validate()?;
        let road = DriveRoad::build(&spec.road, spec.speed.clone())?;
        DriveSimulator::from_parts(road, spec.damping.clone(), spec.duration_s, params, opts)
    }

    /// A simulator from an already built road and damping schedule, for `duration_s` seconds
    /// (samples at 0, 1/fs, …, duration: `round(duration·fs) + 1` of them).
    pub fn from_parts(
        road: DriveRoad,
        damping: DampingSchedule,
        duration_s: f64,
        params: &QuarterCarParams,
        opts: &SimulationOptions,
    ) -> Result<DriveSimulator> {
        DriveSimulator::from_road(road, damping, duration_s, params, opts)
    }
}

impl<R: RoadInput> DriveSimulator<R> {
    /// A simulator over any road, for `duration_s` seconds (samples at 0, 1/fs, …, duration:
    /// `round(duration·fs) + 1` of them), with the linear damper.
    pub fn from_road(
        road: R,
        damping: DampingSchedule,
        duration_s: f64,
        params: &QuarterCarParams,
        opts: &SimulationOptions,
    ) -> Result<DriveSimulator<R>> {
        params.validate()?;
        opts.validate()?;
        check_range(
            "duration_s",
            duration_s,
            1e-6,
            1e9,
            "0 < duration_s <= 1e9 s",
        )?;
        let plant = Plant {
            m_s: params.m_s_kg,
            m_us: params.m_us_kg,
            k_s: params.k_s_n_per_m,
            k_t: params.k_t_n_per_m,
            damper: None,
        };
        let h = 1.0 / opts.internal_rate_hz;
        if h * plant.spectral_radius_bound(damping.max_level()) > RK4_MAX_H_RHO {
            return Err(EstimatorError::OutOfRange {
                name: "internal_rate_hz",
                value: opts.internal_rate_hz,
                expected: "high enough for RK4 stability with this vehicle and damping",
            });
        }
        let z_r0 = road.height_at(0.0);
        if !z_r0.is_finite() {
            return Err(EstimatorError::Numerical(
                "road height at t = 0 is not finite".into(),
            ));
        }
        let n_samples = (duration_s * opts.sample_rate_hz).round() as usize + 1;
        let seed = opts.noise_seed;
        Ok(DriveSimulator {
            road,
            damping,
            plant,
            internal_rate_hz: opts.internal_rate_hz,
            sample_rate_hz: opts.sample_rate_hz,
            steps_per_sample: opts.steps_per_sample(),
            n_samples,
            next_index: 0,
            step: 0,
            x: [z_r0, 0.0, z_r0, 0.0],
            z_r_now: z_r0,
            c_override: None,
            noise: opts.noise,
            rngs: std::array::from_fn(|i| Rng::stream(seed, i as u64)),
            failed: false,
        })
    }

    /// This simulator with a nonlinear damper (friction, asymmetry); call before the first
    /// sample. Refused when invalid or too stiff for RK4 at the internal rate.
    pub fn with_damper(mut self, damper: DamperModel) -> Result<DriveSimulator<R>> {
        damper.validate()?;
        let plant = Plant {
            damper: Some(damper),
            ..self.plant
        };
        let c_max = self.c_override.unwrap_or(0.0).max(self.damping.max_level());
        if plant.spectral_radius_bound(c_max) / self.internal_rate_hz > RK4_MAX_H_RHO {
            return Err(EstimatorError::OutOfRange {
                name: "damper.friction_smoothing_mps",
                value: damper.friction_smoothing_mps,
                expected: "a damper soft enough for RK4 stability at this internal rate",
            });
        }
        self.plant = plant;
        Ok(self)
    }

    /// Number of samples the drive has in total.
    pub fn n_samples(&self) -> usize {
        self.n_samples
    }

    /// Samples already emitted.
    pub fn samples_emitted(&self) -> usize {
        self.next_index
    }

    /// Output sample rate, Hz.
    pub fn sample_rate_hz(&self) -> f64 {
        self.sample_rate_hz
    }

    /// True when the integration produced a non-finite state (the stream then ends).
    pub fn failed(&self) -> bool {
        self.failed
    }

    /// The road being driven.
    pub fn road(&self) -> &R {
        &self.road
    }

    /// Replaces the scheduled damping by a fixed coefficient from the next step on (`None`
    /// returns to the schedule), e.g. a live damper command. Rejected values change nothing.
    pub fn set_damping_override(&mut self, c_ns_per_m: Option<f64>) -> Result<()> {
        if let Some(c) = c_ns_per_m {
            check_range("c_ns_per_m", c, 0.0, 1e7, "0 .. 1e7 N·s/m")?;
            if self.plant.spectral_radius_bound(c) / self.internal_rate_hz > RK4_MAX_H_RHO {
                return Err(EstimatorError::OutOfRange {
                    name: "c_ns_per_m",
                    value: c,
                    expected: "low enough for RK4 stability at this internal rate",
                });
            }
        }
        self.c_override = c_ns_per_m;
        Ok(())
    }

    fn time_of_step(&self, step: u64) -> f64 {
        step as f64 / self.internal_rate_hz
    }

    fn damping_at(&self, t: f64) -> f64 {
        self.c_override.unwrap_or_else(|| self.damping.level_at(t))
    }

    /// One RK4 step of length h from the current step time.
    fn rk4_step(&mut self) {
        let h = 1.0 / self.internal_rate_hz;
        let t0 = self.time_of_step(self.step);
        let c = self.damping_at(t0);
        let z_r_mid = self
            .road
            .height_at((self.step as f64 + 0.5) / self.internal_rate_hz);
        let z_r_end = self.road.height_at(self.time_of_step(self.step + 1));
        let p = &self.plant;
        let x = &self.x;
        let k1 = p.deriv(x, self.z_r_now, c);
        let k2 = p.deriv(&axpy(x, 0.5 * h, &k1), z_r_mid, c);
        let k3 = p.deriv(&axpy(x, 0.5 * h, &k2), z_r_mid, c);
        let k4 = p.deriv(&axpy(x, h, &k3), z_r_end, c);
        for i in 0..4 {
            self.x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
        self.z_r_now = z_r_end;
        self.step += 1;
    }

    fn noisy(&mut self, channel: usize, sigma: f64, value: f64) -> f64 {
        if sigma > 0.0 {
            value + sigma * self.rngs[channel].gaussian()
        } else {
            value
        }
    }

    /// The next sample, or `None` once the drive is over (or the integration failed).
    pub fn next_sample(&mut self) -> Option<DriveSample> {
        if self.failed || self.next_index >= self.n_samples {
            return None;
        }
        if self.next_index > 0 {
            for _ in 0..self.steps_per_sample {
                self.rk4_step();
            }
        }
        if !(self.x.iter().all(|v| v.is_finite()) && self.z_r_now.is_finite()) {
            self.failed = true;
            return None;
        }
        self.next_index += 1;
        let t = self.time_of_step(self.step);
        let c = self.damping_at(t);
        let (a_s, a_us, f_d) = self.plant.accel(&self.x, self.z_r_now, c);
        let v = self.road.speed_at(t);
        let class_true = if v >= MIN_SCORED_SPEED_MPS {
            self.road.class_at(t)
        } else {
            None
        };
        let [z_s, _, z_us, _] = self.x;
        let n = self.noise;
        let m = Measurement {
            t_s: t,
            v_mps: v,
            z_s_m: self.noisy(0, n.pos_m, z_s),
            z_us_m: self.noisy(1, n.pos_m, z_us),
            z_def_m: self.noisy(2, n.pos_m, z_s - z_us),
            zdd_s_mps2: self.noisy(3, n.acc_mps2, a_s),
            zdd_us_mps2: self.noisy(4, n.acc_mps2, a_us),
            f_damper_n: self.noisy(5, n.force_n, f_d),
        };
        Some(DriveSample {
            m,
            z_r_true_m: Some(self.z_r_now),
            class_true,
        })
    }
}

impl<R: RoadInput> Iterator for DriveSimulator<R> {
    type Item = DriveSample;
    fn next(&mut self) -> Option<DriveSample> {
        self.next_sample()
    }
}

/// Simulates the whole drive of `spec`; `progress` (if given) is called with the fraction done
/// (0..=1, about every 1 %, and 1.0 at the end).
pub fn simulate(
    spec: &ScenarioSpec,
    params: &QuarterCarParams,
    opts: &SimulationOptions,
    progress: Option<&mut dyn FnMut(f64)>,
) -> Result<Drive> {
    let sim = DriveSimulator::new(spec, params, opts)?;
    collect(sim, progress)
}

/// Runs a streaming simulator to its end and collects the drive.
pub fn collect<R: RoadInput>(
    mut sim: DriveSimulator<R>,
    mut progress: Option<&mut dyn FnMut(f64)>,
) -> Result<Drive> {
    let n = sim.n_samples();
    if n > MAX_BATCH_SAMPLES {
        return Err(EstimatorError::OutOfRange {
            name: "duration_s",
            value: n as f64 / sim.sample_rate_hz(),
            expected: "at most 2e7 samples in one batch drive (use DriveSimulator to stream)",
        });
    }
    let mut samples = Vec::with_capacity(n);
    let every = (n / 100).max(1);
    while let Some(s) = sim.next_sample() {
        samples.push(s);
        if let Some(p) = progress.as_mut()
            && samples.len().is_multiple_of(every)
        {
            p(samples.len() as f64 / n as f64);
        }
    }
    if sim.failed() {
        return Err(EstimatorError::Numerical(format!(
            "simulation diverged at t = {:.3} s",
            samples.len() as f64 / sim.sample_rate_hz()
        )));
    }
    if let Some(p) = progress.as_mut() {
        p(1.0);
    }
    Ok(Drive {
        samples,
        sample_rate_hz: sim.sample_rate_hz(),
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::iso8608::IsoClass;
    use crate::sim::road::{RoadPiece, RoadSpec};
    use crate::sim::speed::{DriveRoadSpec, SpeedProfile, TemporalRoadSpec};
    use crate::vehicle::VehicleConfig;
    use rustfft::num_complex::Complex64;

    fn sedan() -> QuarterCarParams {
        VehicleConfig::preset("sedan").unwrap().quarter_car
    }

    fn sine_sim(f_hz: f64, amp: f64, c: f64, duration: f64, opts: &SimulationOptions) -> Drive {
        let road = DriveRoad::build(
            &DriveRoadSpec {
                spatial: None,
                temporal: Some(TemporalRoadSpec::Sine {
                    freq_hz: f_hz,
                    amp_m: amp,
                }),
            },
            SpeedProfile::constant(8.0).unwrap(),
        )
        .unwrap();
        let sim = DriveSimulator::from_parts(
            road,
            DampingSchedule::constant(c).unwrap(),
            duration,
            &sedan(),
            opts,
        )
        .unwrap();
        collect(sim, None).unwrap()
    }

    /// z_s/z_r and z_us/z_r of the two-mass model, from its Laplace-domain equations.
    fn transfer(p: &QuarterCarParams, c: f64, f_hz: f64) -> (Complex64, Complex64) {
        let s = Complex64::new(0.0, std::f64::consts::TAU * f_hz);
        let k = Complex64::new(p.k_s_n_per_m, 0.0) + s * c;
        let a = s * s * p.m_s_kg + k;
        let b = s * s * p.m_us_kg + k + p.k_t_n_per_m;
        let den = a * b - k * k;
        let zs = k * p.k_t_n_per_m / den;
        let zus = a * p.k_t_n_per_m / den;
        (zs, zus)
    }

    /// Complex amplitude of `x` at `f_hz` over whole periods (orthogonal projection).
    fn phasor(t: &[f64], x: &[f64], f_hz: f64) -> Complex64 {
        let n = x.len() as f64;
        let w = std::f64::consts::TAU * f_hz;
        let (mut re, mut im) = (0.0, 0.0);
        for (ti, xi) in t.iter().zip(x) {
            re += xi * (w * ti).cos();
            im += xi * (w * ti).sin();
        }
        // x = A sin(wt + φ) = Im(A e^{iφ} e^{iwt}) → phasor relative to sin.
        Complex64::new(2.0 * im / n, 2.0 * re / n)
    }

    #[test]
    fn steady_state_matches_the_transfer_function() {
        let p = sedan();
        for f in [1.5, 7.0] {
            let c = p.c_nominal_ns_per_m;
            let drive = sine_sim(f, 0.01, c, 30.0, &SimulationOptions::default());
            // Last 10 s: whole periods of both frequencies, transients long gone.
            let tail: Vec<&DriveSample> = drive.samples[4000..6000].iter().collect();
            let t: Vec<f64> = tail.iter().map(|s| s.m.t_s).collect();
            let zs: Vec<f64> = tail.iter().map(|s| s.m.z_s_m).collect();
            let zus: Vec<f64> = tail.iter().map(|s| s.m.z_us_m).collect();
            let zr: Vec<f64> = tail.iter().map(|s| s.z_r_true_m.unwrap()).collect();
            let pr = phasor(&t, &zr, f);
            let hs = phasor(&t, &zs, f) / pr;
            let hus = phasor(&t, &zus, f) / pr;
            let (es, eus) = transfer(&p, c, f);
            let err_s = (hs.norm() / es.norm() - 1.0).abs();
            let err_us = (hus.norm() / eus.norm() - 1.0).abs();
            assert!(
                err_s < 0.01,
                "{f} Hz: |z_s/z_r| {} vs {}",
                hs.norm(),
                es.norm()
            );
            assert!(
                err_us < 0.01,
                "{f} Hz: |z_us/z_r| {} vs {}",
                hus.norm(),
                eus.norm()
            );
            assert!((hs.arg() - es.arg()).abs() < 0.01, "{f} Hz phase");
            eprintln!(
                "{f} Hz: |z_s/z_r| sim {:.6} analytic {:.6} (rel err {err_s:.2e}); z_us err {err_us:.2e}",
                hs.norm(),
                es.norm()
            );
        }
    }

    #[test]
    fn samples_obey_the_equations_of_motion() {
        let p = sedan();
        let d = sine_sim(3.0, 0.02, 1500.0, 2.0, &SimulationOptions::default());
        assert_eq!(d.samples.len(), 401);
        assert_eq!(d.sample_rate_hz, 200.0);
        for s in &d.samples {
            let m = s.m;
            assert!((m.z_def_m - (m.z_s_m - m.z_us_m)).abs() < 1e-15);
            let a_s = (-p.k_s_n_per_m * m.z_def_m - m.f_damper_n) / p.m_s_kg;
            assert!((m.zdd_s_mps2 - a_s).abs() < 1e-9 * (1.0 + a_s.abs()));
            let zr = s.z_r_true_m.unwrap();
            let a_us = (p.k_s_n_per_m * m.z_def_m + m.f_damper_n - p.k_t_n_per_m * (m.z_us_m - zr))
                / p.m_us_kg;
            assert!((m.zdd_us_mps2 - a_us).abs() < 1e-9 * (1.0 + a_us.abs()));
            assert_eq!(s.class_true, None);
        }
        // Starts at rest on the road.
        let s0 = d.samples[0];
        assert_eq!((s0.m.z_s_m, s0.m.z_us_m, s0.m.f_damper_n), (0.0, 0.0, 0.0));
        assert!((d.samples[200].m.t_s - 1.0).abs() < 1e-12);
    }

    #[test]
    fn standing_still_stays_at_equilibrium_and_is_not_scored() {
        // Stopped for 2 s on an ISO road (z_r(0) ≠ 0), then moving.
        let spatial = RoadSpec::new(3, vec![RoadPiece::iso(IsoClass::D, 200.0)]);
        let speed = SpeedProfile::new(vec![(0.0, 0.0), (2.0, 0.0), (4.0, 8.0)]).unwrap();
        let road = DriveRoad::build(
            &DriveRoadSpec {
                spatial: Some(spatial),
                temporal: None,
            },
            speed,
        )
        .unwrap();
        let z0 = road.height_at(0.0);
        assert!(z0.abs() > 1e-4);
        let sim = DriveSimulator::from_parts(
            road,
            DampingSchedule::constant(1500.0).unwrap(),
            8.0,
            &sedan(),
            &SimulationOptions::default(),
        )
        .unwrap();
        let d = collect(sim, None).unwrap();
        for s in &d.samples[..400] {
            assert_eq!(s.m.v_mps, 0.0);
            assert_eq!(s.class_true, None);
            assert_eq!(s.m.z_s_m, z0);
            assert_eq!(s.m.z_us_m, z0);
            assert_eq!(s.m.zdd_s_mps2, 0.0);
        }
        assert_eq!(d.samples[1000].class_true, Some(IsoClass::D));
        // 2.1 s: creeping at 0.4 m/s, not scored; 2.5 s: 2 m/s, scored.
        assert_eq!(d.samples[420].class_true, None);
        assert_eq!(d.samples[500].class_true, Some(IsoClass::D));
    }

    #[test]
    fn noise_has_the_configured_std_per_channel_and_is_independent() {
        let noise = SensorNoise::REALISTIC;
        let clean = sine_sim(2.0, 0.01, 1500.0, 100.0, &SimulationOptions::default());
        let opts = SimulationOptions::noisy(noise, 42);
        let noisy = sine_sim(2.0, 0.01, 1500.0, 100.0, &opts);
        let diffs = |f: fn(&Measurement) -> f64| -> Vec<f64> {
            clean
                .samples
                .iter()
                .zip(&noisy.samples)
                .map(|(c, n)| f(&n.m) - f(&c.m))
                .collect()
        };
        let std = |d: &[f64]| (d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64).sqrt();
        type Channel = (fn(&Measurement) -> f64, f64);
        let chans: [Channel; 6] = [
            (|m| m.z_s_m, noise.pos_m),
            (|m| m.z_us_m, noise.pos_m),
            (|m| m.z_def_m, noise.pos_m),
            (|m| m.zdd_s_mps2, noise.acc_mps2),
            (|m| m.zdd_us_mps2, noise.acc_mps2),
            (|m| m.f_damper_n, noise.force_n),
        ];
        let all: Vec<Vec<f64>> = chans.iter().map(|(f, _)| diffs(*f)).collect();
        for (d, (_, sigma)) in all.iter().zip(&chans) {
            let s = std(d);
            assert!((s / sigma - 1.0).abs() < 0.05, "std {s} vs {sigma}");
        }
        // z_def's noise is its own, not z_s − z_us's.
        let corr: f64 = all[0].iter().zip(&all[2]).map(|(a, b)| a * b).sum::<f64>()
            / (all[0].len() as f64 * noise.pos_m * noise.pos_m);
        assert!(corr.abs() < 0.05, "corr {corr}");
        // Truth stays clean, same seed same noise.
        assert_eq!(clean.samples[77].z_r_true_m, noisy.samples[77].z_r_true_m);
        let again = sine_sim(2.0, 0.01, 1500.0, 100.0, &opts);
        assert_eq!(again.samples, noisy.samples);
    }

    #[test]
    fn damping_schedule_switches_and_options_validate() {
        let d = DampingSchedule::new(vec![(0.0, 800.0), (20.0, 1500.0), (40.0, 3000.0)]).unwrap();
        assert_eq!(d.level_at(-1.0), 800.0);
        assert_eq!(d.level_at(19.999), 800.0);
        assert_eq!(d.level_at(20.0), 1500.0);
        assert_eq!(d.level_at(1e6), 3000.0);
        assert_eq!(d.max_level(), 3000.0);
        let name = |e: EstimatorError| match e {
            EstimatorError::OutOfRange { name, .. } => name,
            other => panic!("{other:?}"),
        };
        assert_eq!(
            name(DampingSchedule::new(vec![]).unwrap_err()),
            "damping.levels"
        );
        assert_eq!(
            name(DampingSchedule::new(vec![(0.0, -1.0)]).unwrap_err()),
            "damping.c_ns_per_m"
        );
        assert_eq!(
            name(DampingSchedule::new(vec![(5.0, 1.0), (1.0, 1.0)]).unwrap_err()),
            "damping.t_start_s"
        );
        SimulationOptions::default().validate().unwrap();
        let bad = |o: SimulationOptions| name(o.validate().unwrap_err());
        let def = SimulationOptions::default();
        assert_eq!(
            bad(SimulationOptions {
                internal_rate_hz: 1100.0,
                ..def
            }),
            "internal_rate_hz"
        );
        assert_eq!(
            bad(SimulationOptions {
                internal_rate_hz: 500.0,
                ..def
            }),
            "internal_rate_hz"
        );
        assert_eq!(
            bad(SimulationOptions {
                sample_rate_hz: f64::NAN,
                ..def
            }),
            "sample_rate_hz"
        );
        assert_eq!(
            bad(SimulationOptions {
                noise: SensorNoise {
                    pos_m: -1.0,
                    ..SensorNoise::NONE
                },
                ..def
            }),
            "noise.pos_m"
        );
        // A damper far too stiff for a 1 kHz RK4 is refused, not simulated into NaN.
        let road = DriveRoad::build(
            &DriveRoadSpec::default(),
            SpeedProfile::constant(1.0).unwrap(),
        )
        .unwrap();
        let err = DriveSimulator::from_parts(
            road,
            DampingSchedule::constant(1e6).unwrap(),
            1.0,
            &sedan(),
            &def,
        )
        .unwrap_err();
        assert_eq!(name(err), "internal_rate_hz");
    }

    #[test]
    fn override_and_progress() {
        let road = DriveRoad::build(
            &DriveRoadSpec {
                spatial: None,
                temporal: Some(TemporalRoadSpec::Sine {
                    freq_hz: 5.0,
                    amp_m: 0.01,
                }),
            },
            SpeedProfile::constant(8.0).unwrap(),
        )
        .unwrap();
        let opts = SimulationOptions::default();
        let mut sim = DriveSimulator::from_parts(
            road.clone(),
            DampingSchedule::constant(800.0).unwrap(),
            3.0,
            &sedan(),
            &opts,
        )
        .unwrap();
        sim.set_damping_override(Some(3000.0)).unwrap();
        assert!(sim.set_damping_override(Some(f64::NAN)).is_err());
        let overridden: Vec<DriveSample> = sim.by_ref().collect();
        let reference = DriveSimulator::from_parts(
            road,
            DampingSchedule::constant(3000.0).unwrap(),
            3.0,
            &sedan(),
            &opts,
        )
        .unwrap();
        let mut fractions = Vec::new();
        let mut cb = |f: f64| fractions.push(f);
        let d = collect(reference, Some(&mut cb)).unwrap();
        assert_eq!(overridden, d.samples);
        assert!(fractions.windows(2).all(|w| w[0] <= w[1]));
        assert_eq!(fractions.last(), Some(&1.0));
        assert!(fractions.len() >= 50);
    }

    /// The built-in road behind the generic interface, to check the generic path.
    struct Wrapped(DriveRoad);
    impl RoadInput for Wrapped {
        fn height_at(&self, t_s: f64) -> f64 {
            self.0.height_at(t_s)
        }
        fn speed_at(&self, t_s: f64) -> f64 {
            self.0.speed_at(t_s)
        }
        fn class_at(&self, t_s: f64) -> Option<IsoClass> {
            self.0.class_at(t_s)
        }
    }

    fn iso_road() -> DriveRoad {
        let spatial = RoadSpec::new(5, vec![RoadPiece::iso(IsoClass::D, 400.0)]);
        DriveRoad::build(
            &DriveRoadSpec {
                spatial: Some(spatial),
                temporal: None,
            },
            SpeedProfile::constant(12.0).unwrap(),
        )
        .unwrap()
    }

    #[test]
    fn any_road_and_a_linear_damper_model_give_the_same_drive() {
        let opts = SimulationOptions::noisy(SensorNoise::REALISTIC, 3);
        let damping = DampingSchedule::new(vec![(0.0, 800.0), (5.0, 3000.0)]).unwrap();
        let run = |sim: DriveSimulator| collect(sim, None).unwrap().samples;
        let built_in =
            run(
                DriveSimulator::from_parts(iso_road(), damping.clone(), 10.0, &sedan(), &opts)
                    .unwrap(),
            );
        let generic =
            DriveSimulator::from_road(Wrapped(iso_road()), damping.clone(), 10.0, &sedan(), &opts)
                .unwrap();
        assert_eq!(collect(generic, None).unwrap().samples, built_in);
        let linear_model = DriveSimulator::from_parts(iso_road(), damping, 10.0, &sedan(), &opts)
            .unwrap()
            .with_damper(DamperModel::default())
            .unwrap();
        assert_eq!(run(linear_model), built_in);
        // The default road type keeps the services' spelling compiling (acquisition holds a
        // `Vec<DriveSimulator>` and checks `.any(DriveSimulator::failed)`).
        let sims: Vec<DriveSimulator> = vec![
            DriveSimulator::from_parts(
                iso_road(),
                DampingSchedule::constant(1500.0).unwrap(),
                1.0,
                &sedan(),
                &opts,
            )
            .unwrap(),
        ];
        assert!(!sims.iter().any(DriveSimulator::failed));
    }

    #[test]
    fn a_real_damper_shows_in_the_measured_force() {
        let p = sedan();
        let damper = DamperModel {
            friction_n: 40.0,
            friction_smoothing_mps: 0.01,
            rebound_factor: 1.5,
            compression_factor: 0.5,
        };
        let drive = |d: Option<DamperModel>| {
            let road = DriveRoad::build(
                &DriveRoadSpec {
                    spatial: None,
                    temporal: Some(TemporalRoadSpec::Sine {
                        freq_hz: 3.0,
                        amp_m: 0.01,
                    }),
                },
                SpeedProfile::constant(8.0).unwrap(),
            )
            .unwrap();
            let mut sim = DriveSimulator::from_parts(
                road,
                DampingSchedule::constant(1500.0).unwrap(),
                20.0,
                &p,
                &SimulationOptions::default(),
            )
            .unwrap();
            if let Some(d) = d {
                sim = sim.with_damper(d).unwrap();
            }
            collect(sim, None).unwrap().samples
        };
        let ratio = |s: &[DriveSample]| {
            let tail = &s[2000..];
            let max = tail.iter().map(|x| x.m.f_damper_n).fold(f64::MIN, f64::max);
            let min = tail.iter().map(|x| x.m.f_damper_n).fold(f64::MAX, f64::min);
            max / -min
        };
        let real = drive(Some(damper));
        // Rebound 1.5 vs compression 0.5: the force peaks ~3× higher in extension.
        let r = ratio(&real);
        assert!(
            (1.5..5.0).contains(&r),
            "rebound/compression peak ratio {r}"
        );
        let lin = ratio(&drive(None));
        assert!((lin - 1.0).abs() < 0.1, "linear damper peak ratio {lin}");
        // The sprung equation holds with the measured (actual) force.
        for s in &real {
            let m = s.m;
            let a_s = (-p.k_s_n_per_m * m.z_def_m - m.f_damper_n) / p.m_s_kg;
            assert!((m.zdd_s_mps2 - a_s).abs() < 1e-9 * (1.0 + a_s.abs()));
        }
        let bad = DamperModel {
            friction_smoothing_mps: 0.0,
            ..damper
        };
        let sim = DriveSimulator::from_parts(
            iso_road(),
            DampingSchedule::constant(1500.0).unwrap(),
            1.0,
            &p,
            &SimulationOptions::default(),
        )
        .unwrap();
        match sim.clone().with_damper(bad).unwrap_err() {
            EstimatorError::OutOfRange { name, .. } => {
                assert_eq!(name, "damper.friction_smoothing_mps")
            }
            other => panic!("{other:?}"),
        }
        // Friction so sharp that RK4 at 1 kHz would go unstable is refused, not simulated.
        let stiff = DamperModel {
            friction_n: 5000.0,
            friction_smoothing_mps: 1e-4,
            ..damper
        };
        assert!(sim.with_damper(stiff).is_err());
    }
}
