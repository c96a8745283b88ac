//! Self-calibration: the quarter car and its sensor noise from the sensor columns of an ordinary
//! drive on an unknown road (`roadprof identify` without `z_r_true`).
//!
//! # Method
//! The model is the simulator's and the Kalman observer's (see [`crate::observe::kalman`]):
//!
//! ```text
//! m_s  z̈_s  = −k_s z_def − F                       (sprung mass: no road)
//! m_us z̈_us =  k_s z_def + F − k_t (z_us − z_r)     (wheel: the unknown road)
//! ```
//!
//! 1. **Road-free part.** The sprung equation holds no road, and F is measured in N, so
//!    z̈_s = θ1 z_def + θ2 F gives m_s = −1/θ2 and k_s = θ1/θ2 by least squares after the
//!    0.2–30 Hz band-pass of [`crate::identify::qc_identify`]; ż_def = F/c gives the drive's mean
//!    damping c. The sensor noise levels come from the road-free relations of that module (the
//!    position identity z_s − z_us − z_def, the force channel's white floor, the sprung
//!    residual).
//! 2. **Wheel part: instrumental variables on a distance grid.** Any (k_t, m_us) explains the
//!    data with *some* road (the road is an arbitrary input), so the wheel is identifiable only
//!    through what a road looks like: an ISO 8608 road (w = 2) has a white slope in distance,
//!    i.e. uncorrelated height increments over equal distances. With P = k_s z_def + F (known
//!    once k_s is) the wheel equation, differenced over a distance Δx (signals read at the
//!    instant the wheel was Δx back, by linear interpolation in time), is
//!
//!    ```text
//!    Δz̈_us = (1/m_us) ΔP − (k_t/m_us) Δz_us + (k_t/m_us) Δz_r
//!    ```
//!
//!    Ordinary least squares is biased (z̈_us answers the road at once, so ΔP and Δz_us
//!    correlate with the error, and z_us's sensor noise attenuates its coefficient); the
//!    increments of z̈_us, P and z_us over the Δx-steps 2..6 back are instruments: they
//!    depend on the road behind that point only, which is uncorrelated with the current road
//!    increment, and on sensor noise of other samples. Two-stage least squares gives m_us and
//!    k_t. The distance grid makes the increments uncorrelated whatever the speed profile;
//!    Δx = 0.3 m (default) is coarser than half the shortest ISO analysis wavelength (1/2.83
//!    m), so a road without shorter waves still has uncorrelated increments, and white road
//!    heights (MA(1) increments) are also covered from lag 2 on. Every sample gives a row
//!    (interleaved grids).
//! 3. **Roads of another waviness: the increments whitened.** A road of waviness w has
//!    increments that are a fractional process of order d = (w − 2)/2, correlated at every lag,
//!    and the instruments take that correlation for the wheel (k_t −40 % on a w = 2.4
//!    calibration road). Every variable of the differenced equation, instruments included, is
//!    passed through the same fractional difference (1 − B)^d along the grid (`whiten_taps`
//!    of it), which leaves the equation intact and the road's increments white. d minimises
//!    Sargan's overidentification statistic (how much of the residual the instruments
//!    explain), and is used only when its drop from d = 0 passes an F test against the
//!    minimum; otherwise the road is taken as w = 2. The road's waviness found is reported.
//!    The road's grades are taken off first: a grade lifts every increment by G·Δx, in the
//!    instruments as in the error, so every column of the differenced equation loses its
//!    moving mean over `grade_window_m` of road (the same linear operation on every variable
//!    leaves the equation intact).
//! 4. **Uncertainty.** Every standard error is a delete-one-block jackknife one: the drive is
//!    cut into B contiguous blocks of about `block_s` of driving, the fit is repeated B times
//!    without one block (from the blocks' summed cross-products, so nothing is refitted from
//!    the data), and SE = √((B − 1)/B · Σ (θ₋ᵦ − θ̄)²). The blocks carry the residuals' colour,
//!    which a regression formula would ignore. An earlier version fitted each block on its own
//!    (batch means): a single 10 s block on which the wheel's instruments were weak gave a wild
//!    1/β and standard errors of 40–950 %, refusing calibration drives whose pooled fit was
//!    within 15 % of the car.
//!
//! 5. **Weighted rows (optional, `iv_weight_window_m`).** The error's spread follows the road's
//!    roughness, fourfold per ISO class. Weighted, the fit is repeated with each row weighed by
//!    the inverse mean square of the first fit's residuals within the window around it (the
//!    rows within 2 Δx left out), so every stretch counts by its information instead of its
//!    roughness: feasible weighted two-stage least squares. Off by default: it halves the
//!    standard errors on drives of varying roughness but leans on the smooth stretches, where
//!    the instruments read m_us and k_t a few per cent low.
//!
//! Measured on the project's simulator (`examples/self_calib_eval.rs`, `docs/results.md`):
//! k_t and m_us within a few % on calibration, random-ISO and highway drives, within about 8 %
//! (rms) on calibration roads of w = 1.6 or 2.4. Known limits: a road whose waviness changes
//! from stretch to stretch is whitened for one order only; where the road is white the test
//! still passes on some drives and the whitening then adds a few per cent of error; a road with
//! no waves shorter than 2 Δx biases k_t; stop-and-go drives give larger standard errors.
//!
//! # Refusals
//! Before anything is written the drive must be long enough and fast enough, carry a damper
//! force that moves, and excite the wheel above its sensor noise; after the fit every
//! parameter must lie inside physical ranges (mass and stiffness ratios, natural frequencies,
//! body damping ratio) and be determined to a stated relative standard error. Each refusal is
//! a [`Refusal`] with what was measured and what would help.
//!
//! # The channels against each other
//! Before the fit the channels are set against the corner's kinematics, d²z_def/dt² = z̈_s −
//! z̈_us, and the sprung equation in time. A channel found late (or early) by up to three
//! samples, or a deflection read at another scale than the accelerations' (a sensor on a
//! linkage reads the travel times its motion ratio; beyond ±5 %), is corrected
//! ([`SensorAlignment::applied_to`]) and the whole identification runs on the corrected drive;
//! the correction is reported ([`SelfCalibration::sensors`]) and goes into the vehicle file, so
//! the observers read the drives the same way. A drive whose channels still disagree once
//! corrected, or whose deflection's scale is beyond 0.2–5 (other units), is refused.

use nalgebra::{DMatrix, DVector};

use crate::drive::DriveSample;
use crate::dsp::filters::Biquad;
use crate::error::{EstimatorError, check_range};
use crate::identify::qc_identify::{
    EquationFit, SensorColumns, cascade, dot, noise_levels, regress, rms,
};
use crate::observe::{DEFLECTION_SCALE_RANGE, SensorAlignment};
use crate::vehicle::{QuarterCarParams, SensorNoise};

/// Settings of [`self_calibrate`], physical units.
#[derive(Debug, Clone, PartialEq)]
pub struct SelfCalibSettings {
    /// Least driving time above `min_speed_mps`, s (default 60: the wheel fit needs many
    /// independent road stretches; the standard errors shrink as 1/√duration).
    pub min_moving_s: f64,
    /// Walking pace, m/s: slower samples are not used for the wheel (default 2.0; the road's
    /// temporal spectrum vanishes with the speed and the wheel sees no road).
    pub min_speed_mps: f64,
    /// Largest relative standard error accepted for m_s, m_us, k_s, k_t (default 0.25). The
    /// default observer loses < 0.3 points of accuracy for ±10 % parameter errors and stays
    /// within 0.1 point of the truth-calibrated car for m_us/k_t errors up to 17 %; the drive's
    /// own wheel refit takes over from the calibrated wheel after its first minute. At 0.15
    /// (the default until 2026-12-25) a fifth of the realworld suite's 90 s calibration drives
    /// and one in twenty of its 120 s ones were refused at k_t errors of 15.1–17.8 % stated,
    /// whose cars then read as well as the accepted ones (docs/results.md); an older fit's k_t
    /// 31 % low at 19–24 % stated, before the refit, had cost 4–20 points.
    pub max_rel_std_err: f64,
    /// Block length for the jackknife standard errors, s of driving (default 10; at least 4
    /// and at most 64 blocks).
    pub block_s: f64,
    /// Smallest lag of the instruments, in grid steps Δx (default 2: the increment one step
    /// back shares a point, and its sensor noise, with the current one).
    pub iv_first_lag: usize,
    /// Number of instrument lags from `iv_first_lag` on (default 5).
    pub iv_lags: usize,
    /// Spacing of the distance grid the wheel equation is evaluated on, m of full-size road
    /// (default 0.3: coarser than half the shortest ISO 8608 analysis wavelength, 1/2.83 m, so
    /// even a road without shorter waves has nearly uncorrelated increments on it; 0.2 m
    /// biased k_t by up to +40 % on such roads, 0.5 m left too weak instruments).
    pub iv_grid_m: f64,
    /// Geometric scale of the drive's roads (1 = full size, 0.2 for the 1:5 rig car); scales
    /// the grid.
    pub road_scale: f64,
    /// Floor on the accelerometer noise the excitation check compares against, m/s²
    /// (default 1e-3, the Kalman observer's floor).
    pub acc_noise_floor_mps2: f64,
    /// Half-width of the window, m of full-size road, over which the wheel fit's error is
    /// taken as locally constant when its rows are weighted (default 0: unweighted). The error
    /// is the road's height increment, whose spread grows fourfold per ISO class: unweighted,
    /// the roughest stretch of a calibration drive outweighs the rest of it. Weighted (10 m),
    /// the standard errors of m_us and k_t halve on stop-and-go drives and such drives the
    /// unweighted fit refuses are identified; but the fit then leans on the smooth stretches,
    /// where it reads m_us and k_t 3–6 % low on the project's roads, and the robustness
    /// suite's highway drives lost 0.4 points with it, so it is not the default.
    pub iv_weight_window_m: f64,
    /// Length of the fractional difference that whitens the road's increments, grid steps
    /// (default 60, 18 m; 0: the road is taken as ISO's w = 2). A road of waviness w has
    /// increments correlated as a fractional process of order d = (w − 2)/2, which the
    /// instruments pick up: unwhitened, calibration roads of w = 1.6 / 2.4 read k_t +29 / −40 %
    /// and half of them were refused. Longer filters whiten the longer waves too, but every
    /// row needs that much road behind it since the last stop.
    pub whiten_taps: usize,
    /// Window over which the wheel equation's increments lose their local mean, m of road
    /// (default 100; 0 = kept). A grade G lifts every height increment by G·Δx, far above an
    /// ISO road's own (6 % is 18 mm per 0.3 m against 2–3 mm on a class-B road), and it is in
    /// the instruments as much as in the error: on the realworld suite's calibration roads with
    /// grades up to ±8 % (`--calibration-hills 0.08`) the full-size cars' m_us read +14…+18 %
    /// on average (17–20 % rms) and 4 of 20 drives were refused; with 100 m, 9 % rms and none
    /// refused (50 m: 6–9 % on hills but 10–11 % on level roads, 20 m: 13–17 % on level
    /// roads). The same moving mean is taken off every variable, so the equation holds; the
    /// road's own increments stay white but for a correlation of about Δx / window.
    pub grade_window_m: f64,
    /// Whether channels found out of step (up to ±3 samples) or a deflection of another scale
    /// than the accelerations' are corrected before the fit and reported (default true), or
    /// only refused (false: for drives read through the car's alignment already, such as the
    /// online wheel refit's windows).
    pub correct_channels: bool,
}

impl Default for SelfCalibSettings {
    fn default() -> Self {
        SelfCalibSettings {
            min_moving_s: 60.0,
            min_speed_mps: 2.0,
            max_rel_std_err: 0.25,
            block_s: 10.0,
            iv_first_lag: 2,
            iv_lags: 5,
            iv_grid_m: 0.3,
            road_scale: 1.0,
            acc_noise_floor_mps2: 1e-3,
            iv_weight_window_m: 0.0,
            whiten_taps: 60,
            grade_window_m: 100.0,
            correct_channels: true,
        }
    }
}

/// One identified parameter with its standard error.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ParamEstimate {
    /// Estimate, in the parameter's unit.
    pub value: f64,
    /// Standard error, same unit.
    pub std_err: f64,
}

impl ParamEstimate {
    /// An estimate and its standard error.
    pub fn new(value: f64, std_err: f64) -> ParamEstimate {
        ParamEstimate { value, std_err }
    }

    /// Standard error relative to the value.
    pub fn rel_std_err(&self) -> f64 {
        if self.value != 0.0 {
            (self.std_err / self.value).abs()
        } else {
            f64::INFINITY
        }
    }
}

/// Why a drive cannot identify the car.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// A sensor channel the identification needs is absent (non-finite on most rows).
    MissingChannel,
    /// Too little driving time.
    TooShort,
    /// Too little of the drive is above walking pace.
    SpeedTooLow,
    /// The damper force channel is missing.
    DamperForceMissing,
    /// The damper force does not move above its own noise.
    DamperForceConstant,
    /// The road is too smooth: the wheel's response is within its sensor noise.
    TooSmooth,
    /// The parameters are not determined well enough (no excitation of the mode they set).
    NotDetermined,
    /// The identification lands outside physical ranges.
    NotPhysical,
    /// The channels disagree with the corner's kinematics: the deflection is not the
    /// difference of the doubly integrated accelerations (its scale, a motion ratio), or a
    /// channel is late against the others.
    ChannelsDisagree,
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Refusal::MissingChannel => "channel missing",
            Refusal::TooShort => "drive too short",
            Refusal::SpeedTooLow => "speed too low",
            Refusal::DamperForceMissing => "damper force missing",
            Refusal::DamperForceConstant => "damper force constant",
            Refusal::TooSmooth => "road too smooth",
            Refusal::NotDetermined => "not enough excitation",
            Refusal::NotPhysical => "identification outside physical ranges",
            Refusal::ChannelsDisagree => "channels disagree",
        })
    }
}

/// Error of [`self_calibrate`]: a refusal with its reason, or a failure of the core.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SelfCalibError {
    /// The drive cannot identify the car.
    #[error("cannot identify the car: {reason}: {detail}; {help}")]
    Refused {
        /// Why, as a kind.
        reason: Refusal,
        /// What was measured.
        detail: String,
        /// What would help.
        help: &'static str,
    },
    /// A computation of the core failed.
    #[error(transparent)]
    Estimator(#[from] EstimatorError),
}

impl SelfCalibError {
    /// This error of a drive whose channels were corrected by `sensors` first, saying so.
    fn after_correcting(self, sensors: &SensorAlignment, fs: f64) -> SelfCalibError {
        match self {
            SelfCalibError::Refused {
                reason,
                detail,
                help,
            } => SelfCalibError::Refused {
                reason,
                detail: format!(
                    "{detail} (on the channels corrected first: {})",
                    sensors.describe(fs)
                ),
                help,
            },
            // A car out of range on corrected channels is a refusal of that drive too.
            SelfCalibError::Estimator(e) => SelfCalibError::Refused {
                reason: Refusal::NotPhysical,
                detail: format!(
                    "{e} (on the channels corrected first: {})",
                    sensors.describe(fs)
                ),
                help: "check the channels' units, signs and timing (the correction above is what the kinematics and the sprung-mass equation read)",
            },
        }
    }
}

/// A share as a percentage with enough digits to tell small ones apart (35.0, 0.011).
fn percent(share: f64) -> String {
    let p = 100.0 * share;
    if p >= 1.0 {
        format!("{p:.1}")
    } else {
        format!("{p:.3}")
    }
}

fn refuse<T>(reason: Refusal, detail: String, help: &'static str) -> Result<T, SelfCalibError> {
    Err(SelfCalibError::Refused {
        reason,
        detail,
        help,
    })
}

/// Result of [`self_calibrate`].
#[derive(Debug, Clone, PartialEq)]
pub struct SelfCalibration {
    /// Identified parameters (`c_nominal_ns_per_m` = the drive's mean damping; no levels).
    pub params: QuarterCarParams,
    /// Identified sensor noise (standard deviation per sample).
    pub noise: SensorNoise,
    /// Sprung mass, kg.
    pub m_s: ParamEstimate,
    /// Unsprung mass, kg.
    pub m_us: ParamEstimate,
    /// Suspension stiffness, N/m.
    pub k_s: ParamEstimate,
    /// Tyre stiffness, N/m.
    pub k_t: ParamEstimate,
    /// Mean damping, N·s/m.
    pub c: ParamEstimate,
    /// Sprung equation fit (pre-filtered).
    pub sprung_fit: EquationFit,
    /// Damper fit (pre-filtered).
    pub damper_fit: EquationFit,
    /// Rows of the wheel equation's instrumental-variable fit.
    pub wheel_rows: usize,
    /// The calibration road's waviness as the wheel fit found it, 2 + 2d of the whitening it
    /// used; `None` where the road's increments were white enough to be taken as ISO's w = 2
    /// (or the whitening is off).
    pub road_waviness: Option<f64>,
    /// Driving time above walking pace, s.
    pub moving_s: f64,
    /// Rows used.
    pub samples_used: usize,
    /// How the drive's channels departed from the model's and were corrected before the fit
    /// (the identity when they agreed): what the vehicle file's `[sensors]` holds.
    pub sensors: SensorAlignment,
}

/// The cross-products two-stage least squares needs (Z'Z, Z'X, Z'y) over a set of rows; they
/// add over disjoint row sets, which is what lets the block jackknife refit without a block
/// from sums instead of from the data.
#[derive(Debug, Clone)]
struct IvMoments {
    zz: DMatrix<f64>,
    zx: DMatrix<f64>,
    zy: DVector<f64>,
    rows: usize,
}

impl IvMoments {
    /// The cross-products of the rows `rows` of X (`x`, by column), Z (`z`) and y, each row
    /// weighted by `weight[row]` when given.
    fn of(
        x: &[&[f64]],
        z: &[&[f64]],
        y: &[f64],
        weight: Option<&[f64]>,
        rows: &[usize],
    ) -> IvMoments {
        let (p, q) = (x.len(), z.len());
        // Summed in flat row-major arrays (the same products in the same order as into the
        // matrices, so the same bits): a matrix's index checks cost more than its products.
        let (mut zz, mut zx, mut zy) = (vec![0.0; q * q], vec![0.0; q * p], vec![0.0; q]);
        let mut zr = vec![0.0; q];
        let mut xr = vec![0.0; p];
        for &r in rows {
            let wr = weight.map_or(1.0, |w| w[r]);
            for (v, zj) in zr.iter_mut().zip(z) {
                *v = zj[r];
            }
            for (v, xc) in xr.iter_mut().zip(x) {
                *v = xc[r];
            }
            let yr = y[r];
            for a in 0..q {
                let wz = wr * zr[a];
                for (acc, zb) in zz[a * q + a..(a + 1) * q].iter_mut().zip(&zr[a..]) {
                    *acc += wz * zb;
                }
                for (acc, xc) in zx[a * p..(a + 1) * p].iter_mut().zip(&xr) {
                    *acc += wz * xc;
                }
                zy[a] += wz * yr;
            }
        }
        IvMoments {
            zz: DMatrix::from_fn(q, q, |a, b| zz[a.min(b) * q + a.max(b)]),
            zx: DMatrix::from_row_slice(q, p, &zx),
            zy: DVector::from_vec(zy),
            rows: rows.len(),
        }
    }

    /// `self` without the rows of `part` (a subset of them).
    fn without(&self, part: &IvMoments) -> IvMoments {
        IvMoments {
            zz: &self.zz - &part.zz,
            zx: &self.zx - &part.zx,
            zy: &self.zy - &part.zy,
            rows: self.rows - part.rows,
        }
    }

    /// The moments of all `parts` together.
    fn sum(parts: &[IvMoments]) -> Option<IvMoments> {
        let mut total = parts.first()?.clone();
        for p in &parts[1..] {
            total.zz += &p.zz;
            total.zx += &p.zx;
            total.zy += &p.zy;
            total.rows += p.rows;
        }
        Some(total)
    }

    /// Two-stage least squares β of y ≈ X β; `None` when too few rows or a normal matrix is
    /// singular.
    fn solve(&self) -> Option<Vec<f64>> {
        if self.rows < 10 * self.zz.nrows() {
            return None;
        }
        let ztz_inv = self.zz.clone().try_inverse()?;
        let a = self.zx.transpose() * &ztz_inv * &self.zx;
        let b = self.zx.transpose() * &ztz_inv * &self.zy;
        let beta = a.lu().solve(&b)?;
        beta.iter()
            .all(|v| v.is_finite())
            .then(|| beta.iter().copied().collect())
    }
}

/// A fit on all blocks and its delete-one-block refits (the block jackknife).
struct Jackknife {
    /// β on every row.
    full: Vec<f64>,
    /// β without block b, for every block whose refit is determined.
    leave_one_out: Vec<Vec<f64>>,
    /// Number of blocks.
    blocks: usize,
}

impl Jackknife {
    /// Fits y ≈ X β with instruments Z (Z = X: ordinary least squares) on `rows`, weighted by
    /// `weight` when given, cut into `blocks` contiguous blocks; `None` when the full fit is
    /// not determined.
    fn fit(
        x: &[&[f64]],
        z: &[&[f64]],
        y: &[f64],
        weight: Option<&[f64]>,
        rows: &[usize],
        blocks: usize,
    ) -> Option<Jackknife> {
        let blocks = blocks.max(1);
        let chunk = rows.len() / blocks;
        let parts: Vec<IvMoments> = (0..blocks)
            .map(|b| {
                let hi = if b + 1 == blocks {
                    rows.len()
                } else {
                    (b + 1) * chunk
                };
                IvMoments::of(x, z, y, weight, &rows[b * chunk..hi])
            })
            .collect();
        let total = IvMoments::sum(&parts)?;
        let full = total.solve()?;
        let leave_one_out = parts
            .iter()
            .filter_map(|p| total.without(p).solve())
            .collect();
        Some(Jackknife {
            full,
            leave_one_out,
            blocks,
        })
    }

    /// Delete-one-block jackknife standard error of `param(β)`: √((B − 1)/B · Σ (θ₋ᵦ − θ̄)²).
    /// Each refit keeps (B − 1)/B of the data, so a block on which the instruments happen to be
    /// weak cannot blow the error up as a fit of that block alone does; the blocks (of about
    /// `block_s` of driving) carry the residuals' colour. Infinite when a refit is missing or
    /// not finite.
    fn std_err(&self, param: &dyn Fn(&[f64]) -> f64) -> f64 {
        let vals: Vec<f64> = self.leave_one_out.iter().map(|b| param(b)).collect();
        let b = vals.len();
        if b < 2 || b < self.blocks || vals.iter().any(|v| !v.is_finite()) {
            return f64::INFINITY;
        }
        let m = vals.iter().sum::<f64>() / b as f64;
        let ss = vals.iter().map(|v| (v - m).powi(2)).sum::<f64>();
        ((b - 1) as f64 / b as f64 * ss).sqrt()
    }
}

/// The block jackknife of the least-squares fit y ≈ X θ on the samples from `skip` on, in
/// `blocks` contiguous blocks (`None` when not determined: its standard errors are infinite).
fn least_squares_jackknife(
    cols: &[&[f64]],
    y: &[f64],
    skip: usize,
    blocks: usize,
) -> Option<Jackknife> {
    let rows: Vec<usize> = (skip.min(y.len())..y.len()).collect();
    Jackknife::fit(cols, cols, y, None, &rows, blocks)
}

/// [`Jackknife::std_err`], infinite when there is no jackknife.
fn std_err_of(jack: &Option<Jackknife>, param: &dyn Fn(&[f64]) -> f64) -> f64 {
    jack.as_ref().map_or(f64::INFINITY, |j| j.std_err(param))
}

/// Rows the whitening order's search uses: every SEARCH_THIN-th.
const SEARCH_THIN: usize = 3;
/// The F statistic above which the whitening order found is used (≈ the 15 % point of
/// F(1, 12)). On the w = 2 calibration roads measured the statistic stayed below 1.8 but on
/// one realisation (10.8–11.7); the 5 % point, 4.7, left most w = 2.2 roads unwhitened
/// (k_t −13 % rms 16 % instead of −5.5 / 8.7).
const WHITEN_MIN_F: f64 = 2.5;
/// Range of the whitening order d searched (waviness 2 + 2d: 1.2 .. 2.8).
const WHITEN_D_RANGE: (f64, f64) = (-0.4, 0.4);

/// The minimiser of `f` on [lo, hi]: a grid of step 0.1, then the best point's neighbours at
/// 0.05, then the vertex of the parabola through the best three (f is smooth and unimodal in
/// practice; the vertex is kept inside the last step).
fn minimise_on_grid(f: &dyn Fn(f64) -> f64, (lo, hi): (f64, f64)) -> f64 {
    let n = ((hi - lo) / 0.1).round() as usize;
    let coarse: Vec<(f64, f64)> = (0..=n)
        .map(|i| {
            let d = lo + 0.1 * i as f64;
            (d, f(d))
        })
        .collect();
    let best = coarse
        .iter()
        .copied()
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap_or((0.0, f64::INFINITY));
    let h = 0.05;
    let left = if best.0 - h >= lo {
        f(best.0 - h)
    } else {
        f64::INFINITY
    };
    let right = if best.0 + h <= hi {
        f(best.0 + h)
    } else {
        f64::INFINITY
    };
    let den = left - 2.0 * best.1 + right;
    if !(left.is_finite() && right.is_finite() && den > 0.0) {
        return if left < best.1 && left <= right {
            best.0 - h
        } else if right < best.1 {
            best.0 + h
        } else {
            best.0
        };
    }
    best.0 + (0.5 * h * (left - right) / den).clamp(-h, h)
}

/// Coefficients of the fractional difference (1 − B)^d, taps 0 ..= `taps`: π₀ = 1,
/// π_j = π_{j−1} (j − 1 − d)/j. Applied to the increments of a road of waviness w = 2 + 2d it
/// leaves them (nearly) white.
fn fractional_difference(d: f64, taps: usize) -> Vec<f64> {
    let mut pi = Vec::with_capacity(taps + 1);
    pi.push(1.0);
    for j in 1..=taps {
        let prev = pi[j - 1];
        pi.push(prev * (j as f64 - 1.0 - d) / j as f64);
    }
    pi
}

/// Per sample, the inverse of the mean square of `residual` over the rows `rows` within
/// `half_m` of its distance, leaving out those within `gap_m` (the current row's own error
/// overlaps theirs, so a weight read from them would lean on it). Rows whose window holds too
/// few others get the drive's mean square; a window of exact zeros gets a thousandth of it.
fn local_inverse_spread(
    residual: &[f64],
    dist: &[f64],
    rows: &[usize],
    half_m: f64,
    gap_m: f64,
) -> Vec<f64> {
    let d: Vec<f64> = rows.iter().map(|&r| dist[r]).collect();
    let mut prefix = Vec::with_capacity(rows.len() + 1);
    prefix.push(0.0);
    for &r in rows {
        prefix.push(prefix.last().copied().unwrap_or(0.0) + residual[r] * residual[r]);
    }
    let total = prefix.last().copied().unwrap_or(0.0);
    let overall = total / rows.len().max(1) as f64;
    let floor = 1e-3 * overall;
    let mut weight = vec![0.0; residual.len()];
    let below = |x: f64| d.partition_point(|&v| v < x);
    let at_most = |x: f64| d.partition_point(|&v| v <= x);
    for (i, &r) in rows.iter().enumerate() {
        let (lo, hi) = (below(d[i] - half_m), at_most(d[i] + half_m));
        let (glo, ghi) = (below(d[i] - gap_m), at_most(d[i] + gap_m));
        let count = (hi - lo) - (ghi - glo);
        let sum = (prefix[hi] - prefix[lo]) - (prefix[ghi] - prefix[glo]);
        let mean_square = if count >= 20 {
            sum / count as f64
        } else {
            overall
        };
        weight[r] = 1.0 / mean_square.max(floor).max(f64::MIN_POSITIVE);
    }
    weight
}

/// [`self_calibrate`] on several drives of the same car at `sample_rate_hz`, pooled: every fit
/// and check runs on all of them, and no wheel-equation row reaches from one drive into the
/// next (a missing-speed row between them breaks the distance). More driving, smaller standard
/// errors: two short drives can identify a car neither identifies alone.
pub fn self_calibrate_pooled(
    drives: &[&[DriveSample]],
    sample_rate_hz: f64,
    settings: &SelfCalibSettings,
) -> Result<SelfCalibration, SelfCalibError> {
    if let [one] = drives {
        return self_calibrate(one, sample_rate_hz, settings);
    }
    let gap = DriveSample {
        m: crate::drive::Measurement {
            t_s: f64::NAN,
            v_mps: f64::NAN,
            z_s_m: f64::NAN,
            z_us_m: f64::NAN,
            z_def_m: f64::NAN,
            zdd_s_mps2: f64::NAN,
            zdd_us_mps2: f64::NAN,
            f_damper_n: f64::NAN,
        },
        z_r_true_m: None,
        class_true: None,
    };
    let mut all = Vec::with_capacity(drives.iter().map(|d| d.len() + 1).sum());
    for (i, d) in drives.iter().enumerate() {
        if i > 0 {
            all.push(gap);
        }
        all.extend_from_slice(d);
    }
    self_calibrate(&all, sample_rate_hz, settings)
}

/// Identifies the quarter car and the sensor noise from the sensor columns of one drive
/// (no road truth is read). See the module docs for the method and the refusals.
pub fn self_calibrate(
    samples: &[DriveSample],
    sample_rate_hz: f64,
    settings: &SelfCalibSettings,
) -> Result<SelfCalibration, SelfCalibError> {
    check_range("sample_rate_hz", sample_rate_hz, 10.0, 1e6, "10 .. 1e6 Hz")?;
    check_range(
        "min_moving_s",
        settings.min_moving_s,
        10.0,
        1e6,
        "10 .. 1e6 s",
    )?;
    check_range(
        "min_speed_mps",
        settings.min_speed_mps,
        0.1,
        50.0,
        "0.1 .. 50 m/s",
    )?;
    check_range(
        "max_rel_std_err",
        settings.max_rel_std_err,
        1e-4,
        1.0,
        "1e-4 .. 1",
    )?;
    check_range("block_s", settings.block_s, 1.0, 600.0, "1 .. 600 s")?;
    check_range(
        "iv_first_lag",
        settings.iv_first_lag as f64,
        2.0,
        100.0,
        "2 .. 100 samples",
    )?;
    check_range("iv_lags", settings.iv_lags as f64, 1.0, 50.0, "1 .. 50")?;
    check_range("iv_grid_m", settings.iv_grid_m, 0.01, 5.0, "0.01 .. 5 m")?;
    check_range(
        "whiten_taps",
        settings.whiten_taps as f64,
        0.0,
        400.0,
        "0 (w = 2) .. 400 grid steps",
    )?;
    check_range(
        "grade_window_m",
        settings.grade_window_m,
        0.0,
        1e4,
        "0 (kept) .. 10000 m",
    )?;
    check_range(
        "iv_weight_window_m",
        settings.iv_weight_window_m,
        0.0,
        1e3,
        "0 (unweighted) .. 1000 m",
    )?;
    check_range(
        "road_scale",
        settings.road_scale,
        1e-3,
        1e3,
        "0.001 .. 1000",
    )?;
    check_range(
        "acc_noise_floor_mps2",
        settings.acc_noise_floor_mps2,
        0.0,
        10.0,
        "0 .. 10 m/s²",
    )?;
    calibrate(samples, sample_rate_hz, settings, SensorAlignment::IDENTITY)
}

/// [`self_calibrate`] on `samples` whose channels have been corrected by `applied` already
/// (the identity on the first pass).
fn calibrate(
    samples: &[DriveSample],
    sample_rate_hz: f64,
    settings: &SelfCalibSettings,
    applied: SensorAlignment,
) -> Result<SelfCalibration, SelfCalibError> {
    let fs = sample_rate_hz;
    let dt = 1.0 / fs;
    let n_all = samples.len();

    // Channels.
    let finite_share = |f: &dyn Fn(&DriveSample) -> f64| {
        samples.iter().filter(|s| f(s).is_finite()).count() as f64 / n_all.max(1) as f64
    };
    type Channel<'a> = (&'a str, &'a dyn Fn(&DriveSample) -> f64);
    let channels: [Channel<'_>; 5] = [
        ("v_mps", &|s| s.m.v_mps),
        ("z_def", &|s| s.m.z_def_m),
        ("zdd_s", &|s| s.m.zdd_s_mps2),
        ("zdd_us", &|s| s.m.zdd_us_mps2),
        ("f_damper", &|s| s.m.f_damper_n),
    ];
    for (name, f) in channels {
        let share = finite_share(f);
        if share < 0.5 {
            let (reason, help) = if name == "f_damper" {
                (
                    Refusal::DamperForceMissing,
                    "the sprung-mass equation needs the measured damper force in N: record f_damper",
                )
            } else {
                (
                    Refusal::MissingChannel,
                    "record every sensor column (v_mps, z_def, zdd_s, zdd_us, f_damper)",
                )
            };
            return refuse(
                reason,
                format!(
                    "column '{name}' has a value on {:.0} % of the {n_all} rows",
                    100.0 * share
                ),
                help,
            );
        }
    }
    let complete = |s: &DriveSample| {
        let m = &s.m;
        m.v_mps.is_finite()
            && m.z_def_m.is_finite()
            && m.zdd_s_mps2.is_finite()
            && m.zdd_us_mps2.is_finite()
            && m.f_damper_n.is_finite()
    };
    let moving = samples
        .iter()
        .filter(|s| complete(s) && s.m.v_mps.abs() >= settings.min_speed_mps)
        .count();
    let moving_s = moving as f64 * dt;
    let total_s = n_all as f64 * dt;
    if moving_s < settings.min_moving_s {
        if total_s < settings.min_moving_s {
            return refuse(
                Refusal::TooShort,
                format!(
                    "{total_s:.1} s of data, identification needs ≥ {:.0} s of driving",
                    settings.min_moving_s
                ),
                "record about two minutes of ordinary driving",
            );
        }
        return refuse(
            Refusal::SpeedTooLow,
            format!(
                "{moving_s:.1} s of the {total_s:.1} s are above {:.1} m/s; identification needs ≥ {:.0} s",
                settings.min_speed_mps, settings.min_moving_s
            ),
            "drive faster than walking pace for longer (the wheel sees the road only in motion)",
        );
    }

    // Road-free part on the complete rows (the sprung equation holds at any speed).
    let rows: Vec<&DriveSample> = samples.iter().filter(|s| complete(s)).collect();
    let n = rows.len();
    let cols = SensorColumns::of(&rows);
    let (zdef, azs, azus, force) = (&cols.z_def, &cols.zdd_s, &cols.zdd_us, &cols.force);
    let f_hi = 30.0_f64.min(0.4 * fs);
    let bp = [
        Biquad::highpass(0.2 / fs, std::f64::consts::FRAC_1_SQRT_2),
        Biquad::lowpass(f_hi / fs, std::f64::consts::FRAC_1_SQRT_2),
    ];
    let skip = (5.0 * fs) as usize;
    let f_zdef = cascade(&bp, zdef);
    let f_azs = cascade(&bp, azs);
    let f_azus = cascade(&bp, azus);
    let f_force = cascade(&bp, force);

    // Noise first: the force and excitation checks compare against it.
    let provisional = noise_levels(&cols, 1.0, 0.0, fs, skip);
    // A flat road moves nothing: refuse that first (the force would look constant too).
    let wheel_band = rms(&f_azus[skip.min(n)..]);
    let acc_floor = provisional.acc_floor.max(settings.acc_noise_floor_mps2);
    if wheel_band < 5.0 * acc_floor {
        return refuse(
            Refusal::TooSmooth,
            format!(
                "the wheel's acceleration is {wheel_band:.4} m/s² rms in 0.2–30 Hz, {:.1}× its sensor noise {acc_floor:.4} m/s²",
                wheel_band / acc_floor
            ),
            "drive a rougher road or faster (the wheel must move well above its sensor noise)",
        );
    }
    let force_band = rms(&f_force[skip.min(n)..]);
    let force_floor = provisional.noise.force_n.max(1e-9);
    // White noise alone puts √(2·30 Hz/fs) ≈ 0.55 of its σ into the band: 1.5× is a force that
    // follows something.
    let force_mean = force.iter().sum::<f64>() / n.max(1) as f64;
    let force_sd =
        (force.iter().map(|f| (f - force_mean).powi(2)).sum::<f64>() / n.max(1) as f64).sqrt();
    if force_band <= 1.5 * force_floor || force_sd <= 1.5 * force_floor {
        return refuse(
            Refusal::DamperForceConstant,
            format!(
                "damper force {force_band:.3} N rms in 0.2–30 Hz against a noise floor of {force_floor:.3} N"
            ),
            "drive a rougher road or faster (on a smooth road a light car's damper force stays within the sensor's noise), or check the force sensor: it must follow the damper (N, sign F = c·(ż_s − ż_us))",
        );
    }
    // The deflection's sign against the measured positions, where the drive has them: it
    // settles which channel is reversed where the equations alone leave two readings.
    let deflection_sign = if cols.have_abs {
        let travel: Vec<f64> = cols
            .z_s
            .iter()
            .zip(&cols.z_us)
            .map(|(s, u)| s - u)
            .collect();
        let (theta, _) = regress(&[&cascade(&bp, &travel)], &f_zdef, skip)?;
        Some(if theta[0] < 0.0 { -1.0 } else { 1.0 })
    } else {
        None
    };
    let agreement = channel_agreement(
        &f_zdef,
        &f_azs,
        &f_azus,
        &f_force,
        deflection_sign,
        fs,
        skip,
    )?;
    if applied.is_identity() && settings.correct_channels {
        let found = correction(&agreement)?;
        if !found.is_identity() {
            return calibrate(&found.applied_to(samples, fs), fs, settings, found)
                .map_err(|e| e.after_correcting(&found, fs));
        }
    } else {
        check_lags(&agreement, fs)?;
        check_scale(&agreement)?;
    }
    let blocks = ((moving_s / settings.block_s).floor() as usize).clamp(4, 64);
    let (th, sprung_fit) = regress(&[&f_zdef, &f_force], &f_azs, skip)?;
    let m_s = -1.0 / th[1];
    let k_s = th[0] / th[1];
    let sprung = least_squares_jackknife(&[&f_zdef, &f_force], &f_azs, skip, blocks);
    let m_s_se = std_err_of(&sprung, &|t| -1.0 / t[1]);
    let k_s_se = std_err_of(&sprung, &|t| t[0] / t[1]);
    let mut rate = vec![0.0; n];
    for i in 1..n.saturating_sub(1) {
        rate[i] = (f_zdef[i + 1] - f_zdef[i - 1]) / (2.0 * dt);
    }
    let (cd, damper_fit) = regress(&[&f_force], &rate, skip)?;
    let c = 1.0 / cd[0];
    let c_se = std_err_of(
        &least_squares_jackknife(&[&f_force], &rate, skip, blocks),
        &|t| 1.0 / t[0],
    );
    if !(m_s.is_finite() && m_s > 0.0 && k_s.is_finite() && k_s > 0.0 && c.is_finite() && c > 0.0) {
        return refuse(
            Refusal::NotPhysical,
            format!("sprung-mass equation gives m_s {m_s:.4} kg, k_s {k_s:.1} N/m, c {c:.1} N·s/m"),
            "check the sign conventions: z_def = z_s − z_us, F = c·(ż_s − ż_us) opposes the body's motion",
        );
    }
    let levels = noise_levels(&cols, m_s, k_s, fs, skip);
    let noise = levels.noise;
    noise.validate()?;
    // Wheel part: instrumental variables on the differenced wheel equation.
    let first_lag = settings.iv_first_lag;
    let last_lag = first_lag + settings.iv_lags - 1;
    let take = |f: &dyn Fn(&DriveSample) -> f64| -> Vec<f64> { samples.iter().map(f).collect() };
    let a_raw = take(&|s| s.m.zdd_us_mps2);
    let p_raw = take(&|s| k_s * s.m.z_def_m + s.m.f_damper_n);
    let u_raw = take(&|s| s.m.unsprung_position_m());
    let ok: Vec<bool> = samples
        .iter()
        .enumerate()
        .map(|(k, s)| {
            complete(s) && s.m.v_mps.abs() >= settings.min_speed_mps && u_raw[k].is_finite()
        })
        .collect();
    // The equation holds at every instant; it is differenced over a distance Δx (not a time
    // step) and instrumented by the signals' distance-increments 2Δx, 3Δx, ... back, read off
    // by interpolation at the instants the wheel passed those points. On a distance grid the
    // road increments are white (w = 2) or MA(1) (white heights) whatever the speed, and Δx is
    // coarse enough that a road without waves shorter than 2 Δx still has uncorrelated
    // increments. Every sample gives a row (interleaved grids), so nothing is thrown away.
    let dx = settings.iv_grid_m * settings.road_scale;
    let taps = settings.whiten_taps;
    let n_back = last_lag + 2 + taps;
    // Where the speed is missing the distance travelled is unknown: a jump longer than every
    // lag keeps the rows after it from reaching back across (the lagged points land inside the
    // jump, on a sample that is not valid).
    let unknown_distance = 10.0 * n_back as f64 * dx;
    let mut dist = vec![0.0; n_all];
    for k in 1..n_all {
        let (v0, v1) = (samples[k - 1].m.v_mps.abs(), samples[k].m.v_mps.abs());
        let step = if v0.is_finite() && v1.is_finite() {
            0.5 * (v0 + v1) * dt
        } else {
            unknown_distance
        };
        dist[k] = dist[k - 1] + step;
    }
    // Per usable sample (a row), each signal's increments over the Δx-steps j = 0 .. L back
    // (the signals read at the instants the wheel passed those points, by linear interpolation
    // in time), row-major: the whitening below reads one row's taps contiguously.
    let l_incr = n_back - 1;
    let mut ptr = vec![0usize; n_back];
    let mut at = vec![(0usize, 0.0f64); n_back];
    let mut row_sample = Vec::new();
    let mut table: Vec<f64> = Vec::new();
    let signals: [&[f64]; 3] = [&a_raw, &p_raw, &u_raw];
    for k in 0..n_all {
        let mut good = ok[k];
        at[0] = (k, 0.0);
        for j in 1..n_back {
            let target = dist[k] - j as f64 * dx;
            if target < 0.0 {
                good = false;
                break;
            }
            let p = &mut ptr[j];
            while *p + 1 < k && dist[*p + 1] <= target {
                *p += 1;
            }
            let (i0, i1) = (*p, *p + 1);
            let span = dist[i1] - dist[i0];
            if !(span > 0.0 && ok[i0] && ok[i1] && dist[i0] <= target && target <= dist[i1]) {
                good = false;
                break;
            }
            at[j] = (i0, (target - dist[i0]) / span);
        }
        if !good {
            continue;
        }
        row_sample.push(k);
        for x in signals {
            let value = |(i, w): (usize, f64)| {
                if w == 0.0 {
                    x[i]
                } else {
                    x[i] + w * (x[i + 1] - x[i])
                }
            };
            for j in 0..l_incr {
                table.push(value(at[j]) - value(at[j + 1]));
            }
        }
    }
    let n_rows = row_sample.len();
    if (n_rows as f64) < 0.5 * settings.min_moving_s * fs {
        return refuse(
            Refusal::TooShort,
            format!(
                "{:.1} s of continuous driving above {:.1} m/s with every channel present",
                n_rows as f64 * dt,
                settings.min_speed_mps,
            ),
            "drive longer without stops or sensor gaps",
        );
    }
    if settings.grade_window_m > 0.0 {
        let positions: Vec<f64> = row_sample.iter().map(|&k| dist[k]).collect();
        let half = 0.5 * settings.grade_window_m * settings.road_scale;
        remove_local_mean(&mut table, 3 * l_incr, &positions, half);
    }
    let rows: Vec<usize> = (0..n_rows).collect();
    // Signal `sig`'s increment l·Δx back on every row, whitened by the fractional difference
    // `pi` (π₀ alone: the plain increment).
    let whitened = |sig: usize, l: usize, pi: &[f64], every: usize| -> Vec<f64> {
        (0..n_rows)
            .step_by(every)
            .map(|i| {
                let base = (i * 3 + sig) * l_incr + l;
                pi.iter()
                    .zip(&table[base..base + pi.len()])
                    .map(|(c, v)| c * v)
                    .sum()
            })
            .collect()
    };
    // The differenced wheel equation on every `every`-th row: Δz̈_us, ΔP, Δz_us and the
    // instruments (the three signals' increments at lags first_lag ..= last_lag).
    let equation = |pi: &[f64], every: usize| {
        let mut inst = Vec::with_capacity(3 * settings.iv_lags);
        for l in first_lag..=last_lag {
            inst.push(whitened(1, l, pi, every));
            inst.push(whitened(2, l, pi, every));
            inst.push(whitened(0, l, pi, every));
        }
        (
            whitened(0, 0, pi, every),
            whitened(1, 0, pi, every),
            whitened(2, 0, pi, every),
            inst,
        )
    };
    // Sargan's overidentification statistic N R² of the fit with the road whitened to order d:
    // the instruments explain the residual only as far as the road's increments are not white.
    // Every SEARCH_THIN-th row: neighbouring rows share most of their increments.
    let sargan = |d: f64| -> f64 {
        let pi = fractional_difference(d, taps);
        let (da, dp, du, inst) = equation(&pi, SEARCH_THIN);
        let inst: Vec<&[f64]> = inst.iter().map(Vec::as_slice).collect();
        let all: Vec<usize> = (0..da.len()).collect();
        let m = IvMoments::of(&[&dp, &du], &inst, &da, None, &all);
        let Some(beta) = m.solve() else {
            return f64::INFINITY;
        };
        // Z'u = Z'y − Z'X β and Z'Z come from the fit's own moments: only u'u needs the rows.
        let zu = &m.zy - &m.zx * DVector::from_column_slice(&beta);
        let Some(zz_inv) = m.zz.clone().try_inverse() else {
            return f64::INFINITY;
        };
        let explained = (zu.transpose() * zz_inv * &zu)[(0, 0)];
        let total: f64 = (0..da.len())
            .map(|i| (da[i] - beta[0] * dp[i] - beta[1] * du[i]).powi(2))
            .sum();
        if total > 0.0 {
            all.len() as f64 * explained / total
        } else {
            f64::INFINITY
        }
    };
    // The order is used only where it explains the instruments' excess significantly: an F
    // test of Sargan's statistic at 0 against its minimum, per the minimum's degrees of freedom
    // (the rows' overlap inflates both alike, and cancels).
    let d_hat = if taps == 0 {
        0.0
    } else {
        let d = minimise_on_grid(&sargan, WHITEN_D_RANGE);
        let (j0, jd) = (sargan(0.0), sargan(d));
        let dof = (3 * settings.iv_lags).saturating_sub(3).max(1) as f64;
        let f = (j0 - jd) / (jd / dof);
        if f > WHITEN_MIN_F { d } else { 0.0 }
    };
    let pi = fractional_difference(d_hat, taps);
    let (da, dp, du, inst) = equation(&pi, 1);
    let regs: [&[f64]; 2] = [&dp, &du];
    let wheel = |beta: &[f64]| -> (f64, f64) {
        let m_us = 1.0 / beta[0];
        (m_us, -beta[1] * m_us)
    };
    let inst: Vec<&[f64]> = inst.iter().map(Vec::as_slice).collect();
    let singular = || {
        refuse(
            Refusal::NotDetermined,
            "the wheel equation's instruments are singular (the wheel does not move)".into(),
            "drive a rougher road or faster",
        )
    };
    let Some(mut jack) = Jackknife::fit(&regs, &inst, &da, None, &rows, blocks) else {
        return singular();
    };
    if settings.iv_weight_window_m > 0.0 {
        // Feasible weighted least squares: the first fit's residuals give the error's local
        // spread, and the refit weighs each row by its inverse, so every stretch of the drive
        // counts by its information and not by its roughness.
        let residual: Vec<f64> = (0..n_rows)
            .map(|i| da[i] - jack.full[0] * dp[i] - jack.full[1] * du[i])
            .collect();
        let row_dist: Vec<f64> = row_sample.iter().map(|&k| dist[k]).collect();
        let half = settings.iv_weight_window_m * settings.road_scale;
        let weight = local_inverse_spread(&residual, &row_dist, &rows, half, 2.0 * dx);
        match Jackknife::fit(&regs, &inst, &da, Some(&weight), &rows, blocks) {
            Some(j) => jack = j,
            None => return singular(),
        }
    }
    let (m_us, k_t) = wheel(&jack.full);
    let k_t_e = ParamEstimate::new(k_t, jack.std_err(&|b| wheel(b).1));
    let m_us_e = ParamEstimate::new(m_us, jack.std_err(&|b| wheel(b).0));
    let m_s_e = ParamEstimate::new(m_s, m_s_se);
    let k_s_e = ParamEstimate::new(k_s, k_s_se);
    let c_e = ParamEstimate::new(c, c_se);
    let params = QuarterCarParams::fixed_damping(m_s, m_us, k_s, k_t, c);
    check_physical(&params)?;
    for (name, e) in [
        ("m_s", &m_s_e),
        ("k_s", &k_s_e),
        ("k_t", &k_t_e),
        ("m_us", &m_us_e),
    ] {
        let rel = e.rel_std_err();
        if rel.is_nan() || rel > settings.max_rel_std_err {
            return refuse(
                Refusal::NotDetermined,
                format!(
                    "{name} = {:.4e} ± {:.2e} ({} % standard error, at most {} % accepted)",
                    e.value,
                    e.std_err,
                    percent(e.rel_std_err()),
                    percent(settings.max_rel_std_err)
                ),
                if settings.iv_weight_window_m > 0.0 || name == "m_s" || name == "k_s" {
                    "drive longer, on a rougher road or faster (the wheel-hop mode must be excited well above the sensor noise)"
                } else {
                    "drive longer, on a rougher road or faster (the wheel-hop mode must be excited well above the sensor noise); on a drive whose roughness varies, weighting the wheel's rows (iv_weight_window_m = 10) may identify it"
                },
            );
        }
    }
    Ok(SelfCalibration {
        params,
        noise,
        m_s: m_s_e,
        m_us: m_us_e,
        k_s: k_s_e,
        k_t: k_t_e,
        c: c_e,
        sprung_fit,
        damper_fit,
        wheel_rows: n_rows,
        road_waviness: (d_hat != 0.0).then_some(2.0 + 2.0 * d_hat),
        moving_s,
        samples_used: n,
        sensors: applied,
    })
}

/// Takes off every column of the row-major `table` (`width` values per row, rows at the
/// non-decreasing `positions`) its mean over the rows within `half` of each row's position.
fn remove_local_mean(table: &mut [f64], width: usize, positions: &[f64], half: f64) {
    let n = positions.len();
    let mut windows = Vec::with_capacity(n);
    let (mut lo, mut hi) = (0, 0);
    for &x in positions {
        while positions[lo] < x - half {
            lo += 1;
        }
        while hi + 1 < n && positions[hi + 1] <= x + half {
            hi += 1;
        }
        windows.push((lo, hi));
    }
    let mut prefix = vec![0.0; n + 1];
    for c in 0..width {
        for i in 0..n {
            prefix[i + 1] = prefix[i] + table[i * width + c];
        }
        for (i, &(lo, hi)) in windows.iter().enumerate() {
            table[i * width + c] -= (prefix[hi + 1] - prefix[lo]) / (hi + 1 - lo) as f64;
        }
    }
}

/// Physical-range checks of an identified quarter car (ratios and frequencies, so any size of
/// car, the paper's 1:5 rig car included, passes when it is a car).
pub fn check_physical(p: &QuarterCarParams) -> Result<(), SelfCalibError> {
    p.validate()?;
    let help = "the drive does not determine the car: check units and signs of the columns, or drive longer on a rougher road";
    let (body, wheel) = p.natural_frequencies_hz();
    let zeta = p.c_nominal_ns_per_m / (2.0 * (p.k_s_n_per_m * p.m_s_kg).sqrt());
    let checks = [
        ("m_us/m_s", p.m_us_kg / p.m_s_kg, 0.03, 0.5),
        ("k_t/k_s", p.k_t_n_per_m / p.k_s_n_per_m, 2.0, 40.0),
        ("body frequency (Hz)", body, 0.3, 6.0),
        ("wheel-hop frequency (Hz)", wheel, 3.0, 60.0),
        ("body damping ratio", zeta, 0.02, 3.0),
    ];
    for (name, v, lo, hi) in checks {
        if !(v.is_finite() && v >= lo && v <= hi) {
            return refuse(
                Refusal::NotPhysical,
                format!("{name} = {v:.4} outside {lo} .. {hi}"),
                help,
            );
        }
    }
    Ok(())
}

/// Largest lag, samples, the channels are searched over against each other.
const MAX_CHANNEL_LAG: isize = 3;

/// A channel counts as late when reading it `lag` samples later leaves at most this share of
/// the residual variance it leaves in step. One sample of lag on a full-size car leaves 1–5 %
/// (the wheel accelerometer) or 0.1 % (the force); on the rig car, whose forces are within a
/// few times their noise, lagged regressors fit 20–50 % better with every channel in step.
const LAG_RESIDUAL_SHARE: f64 = 0.1;

/// Relative error of the deflection's scale against the accelerometers' beyond which the
/// deflection is rescaled. Clean drives read 0.9999–1.0003 (full-size cars) and 0.97–1.03 (the
/// rig car, whose modes reach towards fs/20); a scale of 0.9 left uncorrected costs the
/// team's urban drive 0.1 point, 0.7 costs it 5.
const SCALE_TOLERANCE: f64 = 0.05;

/// Unexplained share of the deflection's curvature above which the kinematics cannot tell
/// the body's lag (see [`ChannelAgreement::kinematic_residual`]). The sprung equation alone
/// reads a body and a force late by the same amount nearly as well as both in step, so it
/// fixes only their lag against each other.
const KINEMATICS_WEAK: f64 = 0.03;

/// Largest relative error of the deflection's scale accepted once it has been corrected.
const MAX_SCALE_ERROR: f64 = 0.1;

/// How the channels agree with the corner's kinematics, d²z_def/dt² = z̈_s − z̈_us, and with
/// the road-free sprung-mass equation; all on the band-passed columns.
#[derive(Debug, Clone, Copy, PartialEq)]
struct ChannelAgreement {
    /// z_def's second difference over z̈_s − z̈_us below fs/20 (1 when they agree).
    scale: f64,
    /// Samples z̈_s, z̈_us and F are late against z_def: the lags that fit best.
    lags: [isize; 3],
    /// Share of the deflection's curvature the kinematics leave unexplained at the lags found
    /// (1 − R²): 0.3–0.7 % on the full-size cars, 5–15 % on the rig car, whose wheel hop
    /// reaches towards the Nyquist frequency.
    kinematic_residual: f64,
    /// The signs z̈_s, z̈_us and F read with (−1: reversed), a single reversal taken.
    signs: [f64; 3],
    /// Residual variance with each channel at its lag over that with it in step, the others
    /// at theirs (1 where it is in step): the kinematics' for the wheel accelerometer, the
    /// sprung equation's for the force, the smaller of the two for the body accelerometer.
    residual_share: [f64; 3],
}

impl ChannelAgreement {
    /// The lags that are sure (the residual falls to at most [`LAG_RESIDUAL_SHARE`] of its
    /// in-step value), 0 elsewhere.
    fn sure_lags(&self) -> [isize; 3] {
        let mut lags = [0; 3];
        for (i, lag) in lags.iter_mut().enumerate() {
            if self.residual_share[i] <= LAG_RESIDUAL_SHARE {
                *lag = self.lags[i];
            }
        }
        lags
    }
}

/// What must be corrected of the channels before the fit: the sure lags, and the deflection's
/// scale where it is off by more than [`SCALE_TOLERANCE`]. The model holds only for samples of
/// one instant, and a late channel lands the fit on wrong parameters without saying so (the
/// force one sample late on the team's calibration drive: m_s +5.8 %, k_s −17 %, every
/// standard error small); a deflection read through a linkage is absorbed by the masses but not
/// by the kinematics z_def = z_s − z_us (a motion ratio of 0.7 on the team's urban drive: 93.6
/// against 98.6 %). A scale outside [`DEFLECTION_SCALE_RANGE`] is refused: the column is more
/// likely in other units.
fn correction(a: &ChannelAgreement) -> Result<SensorAlignment, SelfCalibError> {
    let (lo, hi) = DEFLECTION_SCALE_RANGE;
    if !(a.scale.is_finite() && (lo..=hi).contains(&a.scale.abs())) {
        return refuse(
            Refusal::ChannelsDisagree,
            format!(
                "z_def's second derivative is {:.4} × (z̈_s − z̈_us) (1 when z_def = z_s − z_us)",
                a.scale
            ),
            "z_def must be the wheel's travel against the body in m (not mm or cm), the accelerations in m/s²",
        );
    }
    let [body, wheel, force] = a.sure_lags().map(|l| l as i32);
    if a.kinematic_residual > KINEMATICS_WEAK && (body != 0 || force != 0) {
        return refuse(
            Refusal::ChannelsDisagree,
            format!(
                "z̈_s (body accelerometer) and f_damper are out of step, {} sample(s) apart in the sprung-mass equation, but the kinematics leave {:.1} % of z_def's curvature unexplained: which of them is late against z_def cannot be told",
                (a.lags[0] - a.lags[2]).abs(),
                100.0 * a.kinematic_residual
            ),
            "record the channels of one instant on one row (or a higher sample rate, at which the kinematics hold)",
        );
    }
    Ok(SensorAlignment {
        deflection_scale: if (a.scale - 1.0).abs() > SCALE_TOLERANCE {
            a.scale
        } else {
            1.0
        },
        zdd_s_sign: a.signs[0] as i32,
        zdd_us_sign: a.signs[1] as i32,
        f_damper_sign: a.signs[2] as i32,
        zdd_s_lag_samples: body,
        zdd_us_lag_samples: wheel,
        f_damper_lag_samples: force,
    })
}

/// Refuses a drive with a channel still late against the others once corrected (see
/// [`ChannelAgreement`]), naming it and by how much.
fn check_lags(a: &ChannelAgreement, fs: f64) -> Result<(), SelfCalibError> {
    let names = [
        "z̈_s (body accelerometer)",
        "z̈_us (wheel accelerometer)",
        "f_damper",
    ];
    let (shares, sure) = (a.residual_share, a.sure_lags());
    let late: Vec<String> = (0..3)
        .filter(|&i| sure[i] != 0)
        .map(|i| {
            format!(
                "{} is {} sample(s) ({:.1} ms) {} against z_def (the fit's residual falls to {:.2} % of its in-step value)",
                names[i],
                a.lags[i].abs(),
                1e3 * a.lags[i].abs() as f64 / fs,
                if a.lags[i] > 0 { "late" } else { "early" },
                100.0 * shares[i]
            )
        })
        .collect();
    if late.is_empty() {
        return Ok(());
    }
    refuse(
        Refusal::ChannelsDisagree,
        late.join("; "),
        "record the channels of one instant on one row (a sensor read through a slower bus or filter may lag by more than it can be re-aligned, or by a fraction of a sample)",
    )
}

/// Refuses a drive whose deflection is still not the difference of the doubly integrated
/// accelerations once rescaled (see [`ChannelAgreement`]).
fn check_scale(a: &ChannelAgreement) -> Result<(), SelfCalibError> {
    if (a.scale - 1.0).abs() <= MAX_SCALE_ERROR && a.signs == [1.0; 3] {
        return Ok(());
    }
    refuse(
        Refusal::ChannelsDisagree,
        format!(
            "z_def's second derivative is {:.3} × (z̈_s − z̈_us) (1 when z_def = z_s − z_us)",
            a.scale
        ),
        "z_def must be the wheel's travel against the body in m: check the accelerometers' scale and the deflection sensor's linearity",
    )
}

/// The sums of a regression's left-hand side that its fit quality needs.
#[derive(Debug, Clone, Copy)]
struct Moments {
    rows: usize,
    sum: f64,
    sum_of_squares: f64,
}

impl Moments {
    fn of(y: &[f64]) -> Moments {
        Moments {
            rows: y.len(),
            sum: y.iter().sum(),
            sum_of_squares: dot(y, y),
        }
    }
}

/// Least squares y ≈ θ1 a + θ2 b from the sums of products (`gram` = [a·a, a·b, b·b], `xty` =
/// [a·y, b·y]): θ and 1 − R² as [`regress`] gives them for two columns. The residual is
/// y·y − θ·xty: a fit that leaves a share s of y·y unexplained loses log10(1/s) of its sixteen
/// digits to that difference (3 at the 0.1–1 % of noisy drives), far from what the lag and
/// scale tests, at shares of 3–10 %, could feel.
fn fit_two(gram: [f64; 3], xty: [f64; 2], y: Moments) -> Result<([f64; 2], f64), EstimatorError> {
    let [aa, ab, bb] = gram;
    let det = aa * bb - ab * ab;
    if !(det > 1e-12 * aa * bb && det.is_finite()) {
        return Err(EstimatorError::Numerical(
            "singular regression (no excitation?)".into(),
        ));
    }
    let theta = [
        (bb * xty[0] - ab * xty[1]) / det,
        (aa * xty[1] - ab * xty[0]) / det,
    ];
    let residual = (y.sum_of_squares - theta[0] * xty[0] - theta[1] * xty[1]).max(0.0);
    let total = y.sum_of_squares - y.sum * y.sum / y.rows as f64;
    let unexplained = if total > 0.0 { residual / total } else { 1.0 };
    Ok((theta, unexplained))
}

/// Measures [`ChannelAgreement`] from the band-passed columns sampled at `fs`, from row
/// `skip` on. The deflection's second difference is set against Numerov's weighting of the
/// accelerations, (a[k−1] + 10 a[k] + a[k+1]) / 12, which reads a sine as the second
/// difference does to sixth order (at the rig car's 37 Hz wheel hop at 200 Hz both read it
/// 0.89–0.90 ×; against the plain acceleration the rig's fit took a lag for that gain).
fn channel_agreement(
    zdef: &[f64],
    azs: &[f64],
    azus: &[f64],
    force: &[f64],
    deflection_sign: Option<f64>,
    fs: f64,
    skip: usize,
) -> Result<ChannelAgreement, EstimatorError> {
    let n = zdef.len();
    let numerov = |a: &[f64]| -> Vec<f64> {
        (0..n)
            .map(|k| {
                if k == 0 || k + 1 == n {
                    a[k]
                } else {
                    (a[k - 1] + 10.0 * a[k] + a[k + 1]) / 12.0
                }
            })
            .collect()
    };
    let (body_n, wheel_n) = (numerov(azs), numerov(azus));
    let m = MAX_CHANNEL_LAG;
    let (start, end) = (skip as isize + m + 1, n as isize - m - 1);
    if end - start < 1000 {
        return Err(EstimatorError::NotEnoughData(format!(
            "{} rows to check the channels against each other",
            (end - start).max(0)
        )));
    }
    let curvature: Vec<f64> = (start as usize..end as usize)
        .map(|k| (zdef[k + 1] - 2.0 * zdef[k] + zdef[k - 1]) * fs * fs)
        .collect();
    // The kinematics over the body's and the wheel's lags, and the sprung equation
    // m_s z̈_s + k_s z_def + F = 0 over the body's and the force's: each fit's residual
    // variance and coefficients, from the sums of products of the lagged columns (each taken
    // once; a regression per pair of lags read every row eight times).
    fn lagged(x: &[f64], (start, end): (isize, isize), lag: isize) -> &[f64] {
        &x[(start + lag) as usize..(end + lag) as usize]
    }
    let span = (start, end);
    let lags: Vec<isize> = (-m..=m).collect();
    // A column's products with itself and with a fixed one, at every lag.
    let per_lag = |x: &[f64], other: &[f64]| -> (Vec<f64>, Vec<f64>) {
        lags.iter()
            .map(|&l| {
                let column = lagged(x, span, l);
                (dot(column, column), dot(column, other))
            })
            .unzip()
    };
    // Every pair (body's lag, other channel's lag), in the order of the grid below.
    let over_lags = |fit: &dyn Fn(usize, usize) -> Result<([f64; 2], f64), EstimatorError>| {
        let (mut unexplained, mut thetas) = (Vec::new(), Vec::new());
        for i in 0..lags.len() {
            for j in 0..lags.len() {
                let (theta, share) = fit(i, j)?;
                unexplained.push(share);
                thetas.push(theta);
            }
        }
        Ok::<_, EstimatorError>((unexplained, thetas))
    };
    let (body_body, body_curvature) = per_lag(&body_n, &curvature);
    let (wheel_wheel, wheel_curvature) = per_lag(&wheel_n, &curvature);
    let curvature_moments = Moments::of(&curvature);
    let (kin, kin_theta) = over_lags(&|i, j| {
        let cross = dot(
            lagged(&body_n, span, lags[i]),
            lagged(&wheel_n, span, lags[j]),
        );
        fit_two(
            [body_body[i], cross, wheel_wheel[j]],
            [body_curvature[i], wheel_curvature[j]],
            curvature_moments,
        )
    })?;
    let deflection = lagged(zdef, span, 0);
    let deflection_deflection = dot(deflection, deflection);
    let (force_force, force_deflection) = per_lag(force, deflection);
    let bodies: Vec<(Moments, f64)> = lags
        .iter()
        .map(|&l| {
            let body = lagged(azs, span, l);
            (Moments::of(body), dot(body, deflection))
        })
        .collect();
    let (sprung, sprung_theta) = over_lags(&|i, j| {
        let (body_moments, body_deflection) = bodies[i];
        let cross = dot(lagged(azs, span, lags[i]), lagged(force, span, lags[j]));
        fit_two(
            [deflection_deflection, force_deflection[j], force_force[j]],
            [body_deflection, cross],
            body_moments,
        )
    })?;
    // Where the fit at lags (ls, l) sits in a grid laid out as above.
    let side = (2 * m + 1) as usize;
    let cell = |ls: isize, l: isize| (ls + m) as usize * side + (l + m) as usize;
    let at = |grid: &[f64], ls: isize, l: isize| grid[cell(ls, l)];
    let share = |best: f64, step: f64| if step > 0.0 { best / step } else { 1.0 };
    // The lag of the other channel that fits best with the body at `ls`.
    let best_other = |grid: &[f64], ls: isize| {
        (-m..=m)
            .min_by(|&a, &b| at(grid, ls, a).total_cmp(&at(grid, ls, b)))
            .unwrap_or(0)
    };
    // The body's lag is read by both equations: the kinematics, where the wheel's acceleration
    // dominates and can hide it, and the sprung equation, where a body and a force late by the
    // same amount fit nearly as well as both in step. Each is scored by its residual over its
    // in-step one, and the body's lag is the one whose two scores add to the least.
    let score = |ls: isize| {
        share(at(&kin, ls, best_other(&kin, ls)), at(&kin, 0, 0))
            + share(at(&sprung, ls, best_other(&sprung, ls)), at(&sprung, 0, 0))
    };
    let candidate = (-m..=m)
        .min_by(|&a, &b| score(a).total_cmp(&score(b)))
        .unwrap_or(0);
    // How sure the body's lag is. Where the kinematics hold, the scores above attribute it,
    // and it is sure when the two equations together leave little of their in-step residual
    // (the sprung equation's, or the kinematics'). Where they do not (the rig car), only the
    // body's own evidence counts: the kinematics against the body in step, and the sprung
    // equation against the body and the force both moved back by the body's lag, which keeps
    // their lag against each other (all that equation is sure of).
    let body_share = if candidate == 0 {
        1.0
    } else {
        let (lu, lf) = (best_other(&kin, candidate), best_other(&sprung, candidate));
        let kinematic = share(at(&kin, candidate, lu), at(&kin, 0, lu));
        if at(&kin, candidate, lu) <= KINEMATICS_WEAK {
            kinematic.min(share(at(&sprung, candidate, lf), at(&sprung, 0, 0)))
        } else {
            let moved_back = lf - candidate;
            let sprung_share = if moved_back.abs() <= m {
                share(at(&sprung, candidate, lf), at(&sprung, 0, moved_back))
            } else {
                1.0
            };
            kinematic.min(sprung_share)
        }
    };
    let body_lag = if body_share <= LAG_RESIDUAL_SHARE {
        candidate
    } else {
        0
    };
    let (wheel_lag, force_lag) = (best_other(&kin, body_lag), best_other(&sprung, body_lag));
    // How much each other channel's own shift explains, the body at its lag.
    let wheel_share = share(at(&kin, body_lag, wheel_lag), at(&kin, body_lag, 0));
    let force_share = share(at(&sprung, body_lag, force_lag), at(&sprung, body_lag, 0));
    let wheel_sure = if wheel_share <= LAG_RESIDUAL_SHARE {
        wheel_lag
    } else {
        0
    };
    // The scale where the finite differences are exact enough: below fs/20 (a rig car's
    // wheel hop and road reach towards the Nyquist frequency, where Numerov's weights and the
    // second difference part: 0.70 against 0.57 at 0.4 fs, and its scale read 0.82–0.88).
    let q = std::f64::consts::FRAC_1_SQRT_2;
    let slow = [Biquad::lowpass(0.05, q), Biquad::lowpass(0.05, q)];
    let slow_curvature = cascade(&slow, &curvature);
    // The channels' signs (an accelerometer mounted upside down, a load cell or a deflection
    // sensor of the other convention). In the sprung equation z̈_s = θ1 z_def + θ2 F both
    // θ1 = −k_s/m_s and θ2 = −1/m_s are negative; one of the three channels reversed turns the
    // signs of the two coefficients it touches: z̈_s both, F θ2 only, z_def θ1 only (which the
    // kinematics' scale then reads as negative). Two reversed read as the third: with the
    // deflection's sign known from the positions (`deflection_sign`) θ1 gives the body's and
    // θ2 the force's; without them a single reversal is taken. In the kinematics, curvature =
    // θ_b z̈_s + θ_w z̈_us with θ_w = −θ_b gives z̈_us's sign against the body's.
    let sprung_theta = &sprung_theta[cell(body_lag, force_lag)];
    let (body_sign, force_sign) = match deflection_sign {
        Some(d) => {
            let body_sign = if sprung_theta[0] * d > 0.0 { -1.0 } else { 1.0 };
            (
                body_sign,
                if sprung_theta[1] * body_sign > 0.0 {
                    -1.0
                } else {
                    1.0
                },
            )
        }
        None => match (sprung_theta[0] > 0.0, sprung_theta[1] > 0.0) {
            (true, true) => (-1.0, 1.0),
            (false, true) => (1.0, -1.0),
            _ => (1.0, 1.0),
        },
    };
    let kinematic_theta = &kin_theta[cell(body_lag, wheel_sure)];
    let wheel_sign = if kinematic_theta[0] * kinematic_theta[1] > 0.0 {
        -body_sign
    } else {
        body_sign
    };
    let relative: Vec<f64> = lagged(&body_n, span, body_lag)
        .iter()
        .zip(lagged(&wheel_n, span, wheel_sure))
        .map(|(b, w)| body_sign * b - wheel_sign * w)
        .collect();
    // The accelerations on the curvature, not the other way: there the accelerometers' noise
    // is the larger (on the rig car the other way round read 0.32–0.46 from their noise).
    let (inverse, _) = regress(
        &[&slow_curvature],
        &cascade(&slow, &relative),
        skip.min(1000),
    )?;
    Ok(ChannelAgreement {
        scale: 1.0 / inverse[0],
        kinematic_residual: at(&kin, body_lag, wheel_lag),
        signs: [body_sign, wheel_sign, force_sign],
        lags: [body_lag, wheel_lag, force_lag],
        residual_share: [body_share, wheel_share, force_share],
    })
}

/// The Kalman observer's road estimate for every sample of a drive (one value per sample, in
/// order; invalid outputs are kept as the observer gave them), the channels read through the
/// vehicle's sensor alignment. Used as the input of the paper observer's ARX fit when no road
/// truth exists: the self-calibrated car's best road.
pub fn kalman_road(
    vehicle: &crate::vehicle::VehicleConfig,
    samples: &[DriveSample],
    settings: &crate::observe::kalman::KalmanSettings,
) -> Result<Vec<f64>, EstimatorError> {
    use crate::pipeline::RoadObserver;
    // Read at once, the drive's offsets are its means: known from the first sample, where the
    // filter would learn them over its first seconds (and its road would carry that start). The
    // filter then has none to find: its offset states would only take up the road's slow part,
    // which the ARX fit needs (with them, its model of the team's calibration drive had a pole at
    // |z| = 1.0001 and was refused).
    let samples = offsets_removed(&vehicle.sensors.applied_to(samples, vehicle.sample_rate_hz));
    let settings = crate::observe::kalman::KalmanSettings {
        sensor_offsets: crate::observe::kalman::SensorOffsetModel::NONE,
        ..settings.clone()
    };
    let mut obs = crate::observe::kalman::KalmanObserver::new(vehicle, &settings)?;
    let mut out = Vec::with_capacity(samples.len());
    for s in &samples {
        if let Some(o) = obs.step(&s.m) {
            out.push(o.z_r_hat_m);
        }
    }
    obs.finish(&mut |o| out.push(o.z_r_hat_m));
    if out.len() != samples.len() {
        return Err(EstimatorError::Numerical(format!(
            "Kalman road: {} outputs for {} samples",
            out.len(),
            samples.len()
        )));
    }
    Ok(out)
}

/// `samples` with each of the channels the Kalman observer reads (z_def, z̈_s, z̈_us, F) less
/// its mean over the drive (over its finite values; a non-finite value stays as it is).
fn offsets_removed(samples: &[DriveSample]) -> Vec<DriveSample> {
    fn channels(m: &mut crate::drive::Measurement) -> [&mut f64; 4] {
        [
            &mut m.z_def_m,
            &mut m.zdd_s_mps2,
            &mut m.zdd_us_mps2,
            &mut m.f_damper_n,
        ]
    }
    let mut out = samples.to_vec();
    let (mut sum, mut count) = ([0.0; 4], [0usize; 4]);
    for s in &mut out {
        for (i, x) in channels(&mut s.m).into_iter().enumerate() {
            if x.is_finite() {
                sum[i] += *x;
                count[i] += 1;
            }
        }
    }
    let mean: [f64; 4] = std::array::from_fn(|i| sum[i] / count[i].max(1) as f64);
    for s in &mut out {
        for (x, offset) in channels(&mut s.m).into_iter().zip(mean) {
            *x -= offset;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::quarter_car::{SimulationOptions, simulate};
    use crate::sim::scenario::build_scenario;
    use crate::vehicle::VehicleConfig;

    /// A noisy simulated drive of `car` with the truth columns removed.
    fn blind_drive(car: &VehicleConfig, scenario: &str, seed: u64) -> Vec<DriveSample> {
        let spec = build_scenario(scenario, car, seed).unwrap();
        let opts = SimulationOptions::noisy(SensorNoise::REALISTIC, seed + 1000);
        let mut drive = simulate(&spec, &car.quarter_car, &opts, None).unwrap();
        for s in &mut drive.samples {
            s.z_r_true_m = None;
            s.class_true = None;
        }
        drive.samples
    }

    /// Rows at 200 Hz and the calibration scenario's 30 km/h that a wheel row reaches back:
    /// the instruments' last lag, its increment and the whitening's taps, in grid steps.
    fn reach_rows(st: &SelfCalibSettings) -> f64 {
        let steps = (st.iv_first_lag + st.iv_lags + st.whiten_taps) as f64;
        steps * st.iv_grid_m / (30.0 / 3.6) * 200.0
    }

    /// y = 2 x + e with unit Gaussian e on 20 blocks of 500 rows; in `dead_block` x is nearly
    /// zero (no excitation there).
    fn regression_rows(dead_block: Option<usize>) -> (Vec<f64>, Vec<f64>) {
        let mut rng = crate::sim::rng::Rng::new(11);
        let (mut x, mut y) = (Vec::new(), Vec::new());
        for i in 0..10_000 {
            let gain = if dead_block == Some(i / 500) {
                1e-4
            } else {
                1.0
            };
            let xi = gain * rng.gaussian();
            x.push(xi);
            y.push(2.0 * xi + rng.gaussian());
        }
        (x, y)
    }

    #[test]
    fn jackknife_standard_error_matches_least_squares_theory_and_survives_a_dead_block() {
        for dead in [None, Some(7)] {
            let (x, y) = regression_rows(dead);
            let rows: Vec<usize> = (0..x.len()).collect();
            let jack = Jackknife::fit(&[&x], &[&x], &y, None, &rows, 20).unwrap();
            let sxx: f64 = x.iter().map(|v| v * v).sum();
            // White unit noise: SE(slope) = 1/√Σx².
            let theory = 1.0 / sxx.sqrt();
            let se = jack.std_err(&|b| b[0]);
            assert!((jack.full[0] - 2.0).abs() < 4.0 * theory, "{:?}", jack.full);
            assert!(
                (se / theory - 1.0).abs() < 0.4,
                "dead block {dead:?}: jackknife {se:.5} against theory {theory:.5}"
            );
            // A 1/β parameter (as m_us = 1/β₀) stays bounded too.
            let inv = jack.std_err(&|b| 1.0 / b[0]);
            assert!(inv.is_finite() && inv < 0.01, "{inv}");
        }
    }

    fn reason(r: Result<SelfCalibration, SelfCalibError>) -> Refusal {
        match r {
            Err(SelfCalibError::Refused { reason, .. }) => reason,
            other => panic!("expected a refusal, got {other:?}"),
        }
    }

    #[test]
    fn recovers_two_cars_without_the_road() {
        // Tolerances: the sprung-mass equation is exact up to noise (1 %); the wheel's
        // instrumental variables have standard errors of 2–6 % on a two-minute drive, so 12 %
        // is about 2–3 standard errors; the reported standard error must be honest (the error
        // within 4 of them) and small.
        for (name, scenario, seed) in [("sedan", "calibration", 5), ("suv", "random-iso", 6)] {
            let car = VehicleConfig::preset(name).unwrap();
            let data = blind_drive(&car, scenario, seed);
            let id = self_calibrate(&data, 200.0, &SelfCalibSettings::default()).unwrap();
            let q = &car.quarter_car;
            // c is the drive's mean damping (its fit differentiates a noisy deflection, a few %
            // high): checked for the value only.
            let c_rel = id.c.value / q.c_nominal_ns_per_m - 1.0;
            assert!(c_rel.abs() < 0.05, "{name} c: {:?}", id.c);
            for (param, e, want, tol) in [
                ("m_s", id.m_s, q.m_s_kg, 0.01),
                ("k_s", id.k_s, q.k_s_n_per_m, 0.01),
                ("m_us", id.m_us, q.m_us_kg, 0.12),
                ("k_t", id.k_t, q.k_t_n_per_m, 0.12),
            ] {
                let rel = e.value / want - 1.0;
                assert!(
                    rel.abs() < tol,
                    "{name} {param}: {} vs {want} ({rel:+.3})",
                    e.value
                );
                assert!(
                    e.std_err > 0.0 && e.rel_std_err() < 0.1,
                    "{name} {param}: standard error {e:?}"
                );
                assert!(
                    (e.value - want).abs() < 4.0 * e.std_err + 0.002 * want,
                    "{name} {param}: error {} beyond 4 standard errors {e:?}",
                    e.value - want
                );
            }
            let p = &id.params;
            assert_eq!(p.m_us_kg, id.m_us.value);
            assert!((id.noise.pos_m / 1e-4 - 1.0).abs() < 0.1, "{:?}", id.noise);
            check_physical(p).unwrap();
        }
    }

    #[test]
    fn the_fractional_difference_has_the_binomial_coefficients() {
        assert_eq!(fractional_difference(0.0, 3), vec![1.0, 0.0, 0.0, 0.0]);
        assert_eq!(fractional_difference(1.0, 3), vec![1.0, -1.0, 0.0, 0.0]);
        let pi = fractional_difference(0.3, 3);
        for (got, want) in pi.iter().zip([1.0, -0.3, -0.105, -0.0595]) {
            assert!((got - want).abs() < 1e-12, "{pi:?}");
        }
        // (1 − B)^d (1 − B)^−d = 1: the two filters convolved leave the identity.
        let (a, b) = (
            fractional_difference(0.2, 40),
            fractional_difference(-0.2, 40),
        );
        for n in 0..=40 {
            let c: f64 = (0..=n).map(|j| a[j] * b[n - j]).sum();
            assert!(
                (c - if n == 0 { 1.0 } else { 0.0 }).abs() < 1e-12,
                "{n}: {c}"
            );
        }
    }

    /// A blind 150 s drive of `car` at 8–20 m/s over B–D stretches of 100 m, every one of
    /// waviness `w`, from the IFFT road generator.
    fn wavy_drive(car: &VehicleConfig, w: f64, seed: u64) -> Vec<DriveSample> {
        road_drive(car, w, None, seed)
    }

    /// [`wavy_drive`] on a road with the vertical alignment `hills`.
    fn road_drive(
        car: &VehicleConfig,
        w: f64,
        hills: Option<crate::sim::road_ifft::Hills>,
        seed: u64,
    ) -> Vec<DriveSample> {
        use crate::iso8608::IsoClass;
        use crate::sim::quarter_car::{DampingSchedule, DriveSimulator, collect};
        use crate::sim::road_ifft::{RoughDrive, RoughRoad, RoughRoadSpec, Stretch};
        use crate::sim::speed::SpeedProfile;
        let classes = [IsoClass::C, IsoClass::B, IsoClass::D];
        let stretches = (0..30)
            .map(|i| {
                let class = classes[i % classes.len()];
                Stretch {
                    class,
                    length_m: 100.0,
                    gd_n0_m3: class.gd_geometric_mean_m3(),
                    waviness: w,
                }
            })
            .collect();
        let mut spec = RoughRoadSpec::new(seed, stretches);
        spec.hills = hills;
        let road = RoughRoad::build(&spec).unwrap();
        let speed = SpeedProfile::new(vec![(0.0, 8.0), (50.0, 20.0), (100.0, 12.0), (150.0, 16.0)])
            .unwrap();
        let damping = DampingSchedule::constant(car.quarter_car.c_nominal_ns_per_m).unwrap();
        let opts = SimulationOptions::noisy(SensorNoise::REALISTIC, seed + 1000);
        let sim = DriveSimulator::from_road(
            RoughDrive { road, speed },
            damping,
            150.0,
            &car.quarter_car,
            &opts,
        )
        .unwrap();
        let mut drive = collect(sim, None).unwrap();
        for s in &mut drive.samples {
            s.z_r_true_m = None;
            s.class_true = None;
        }
        drive.samples
    }

    #[test]
    fn a_hilly_calibration_road_identifies_the_wheel_once_its_grades_are_taken_off() {
        // Grades up to ±8 % lift every 0.3 m increment by up to 24 mm, in the instruments as in
        // the error: kept, they read the wheel heavy or leave it undetermined.
        let car = VehicleConfig::preset("sedan").unwrap();
        let q = &car.quarter_car;
        let hills = crate::sim::road_ifft::Hills {
            max_grade: 0.08,
            tangent_m: (100.0, 400.0),
            curve_m_per_pct: 12.0,
        };
        let kept = SelfCalibSettings {
            grade_window_m: 0.0,
            ..SelfCalibSettings::default()
        };
        let mut kept_errors = Vec::new();
        for seed in [31, 32] {
            let drive = road_drive(&car, 2.0, Some(hills), seed);
            kept_errors.push(match self_calibrate(&drive, 200.0, &kept) {
                Ok(id) => (id.m_us.value / q.m_us_kg - 1.0).abs(),
                Err(e) => {
                    assert!(matches!(e, SelfCalibError::Refused { .. }), "{e}");
                    f64::INFINITY
                }
            });
            let id = self_calibrate(&drive, 200.0, &SelfCalibSettings::default()).unwrap();
            for (param, e, want) in [("m_us", id.m_us, q.m_us_kg), ("k_t", id.k_t, q.k_t_n_per_m)] {
                let err = e.value - want;
                assert!(
                    err.abs() < 0.12 * want && err.abs() < 3.0 * e.std_err,
                    "seed {seed} {param}: {} against {want} ({e:?})",
                    e.value
                );
            }
        }
        assert!(
            kept_errors.iter().any(|e| *e > 0.12),
            "the grades kept in cost nothing: m_us errors {kept_errors:?}"
        );
    }

    #[test]
    fn the_local_mean_is_taken_off_each_column_over_its_window_only() {
        // Two columns on rows 0.5 m apart: a grade-like ramp plus a constant, and a constant.
        let positions: Vec<f64> = (0..200).map(|i| 0.5 * i as f64).collect();
        let mut table: Vec<f64> = positions
            .iter()
            .flat_map(|x| [0.01 * x + 3.0, 7.0])
            .collect();
        remove_local_mean(&mut table, 2, &positions, 10.0);
        for (i, row) in table.chunks(2).enumerate() {
            assert!(row[1].abs() < 1e-12, "constant left at row {i}: {}", row[1]);
            // A line keeps nothing where its window is whole, and only its one-sided part
            // near the ends.
            if (20..180).contains(&i) {
                assert!(row[0].abs() < 1e-12, "ramp left at row {i}: {}", row[0]);
            } else {
                assert!(
                    row[0].abs() <= 0.01 * 10.0 / 2.0 + 1e-12,
                    "row {i}: {}",
                    row[0]
                );
            }
        }
    }

    #[test]
    fn a_calibration_road_of_another_waviness_is_whitened_for() {
        // On roads of w = 2.4 the increments are correlated (a fractional process of order
        // 0.2) and the unwhitened instruments read k_t 30–45 % low; whitened, the fit finds the
        // road's waviness and the wheel within 12 % and 3 standard errors. On w = 2 nothing is
        // whitened.
        let car = VehicleConfig::preset("sedan").unwrap();
        let q = &car.quarter_car;
        let plain = SelfCalibSettings {
            whiten_taps: 0,
            ..SelfCalibSettings::default()
        };
        let wavy = wavy_drive(&car, 2.4, 21);
        match self_calibrate(&wavy, 200.0, &plain) {
            Ok(id) => assert!(
                id.k_t.value < 0.85 * q.k_t_n_per_m,
                "unwhitened k_t {:?} against {}",
                id.k_t,
                q.k_t_n_per_m
            ),
            Err(e) => assert!(matches!(e, SelfCalibError::Refused { .. }), "{e}"),
        }
        let id = self_calibrate(&wavy, 200.0, &SelfCalibSettings::default()).unwrap();
        let w = id.road_waviness.expect("a road of w = 2.4 read as white");
        assert!((w - 2.4).abs() < 0.2, "road waviness {w}");
        for (param, e, want) in [("m_us", id.m_us, q.m_us_kg), ("k_t", id.k_t, q.k_t_n_per_m)] {
            let err = e.value - want;
            assert!(
                err.abs() < 0.12 * want && err.abs() < 3.0 * e.std_err,
                "{param}: {} against {want} ({e:?})",
                e.value
            );
        }
        let iso = self_calibrate(
            &wavy_drive(&car, 2.0, 22),
            200.0,
            &SelfCalibSettings::default(),
        )
        .unwrap();
        assert_eq!(iso.road_waviness, None);
    }

    #[test]
    fn the_row_weights_follow_the_local_spread_and_skip_the_rows_nearest() {
        // Residuals of spread 1 on the first 100 m and 4 on the next, one row every 0.1 m:
        // away from the join each row's weight is 1/spread² within the scatter of a mean square
        // of about 160 values (±11 %); a large residual next to a row does not lower its weight.
        let mut rng = crate::sim::rng::Rng::new(3);
        let n = 2000;
        let dist: Vec<f64> = (0..n).map(|i| 0.1 * i as f64).collect();
        let mut residual: Vec<f64> = (0..n)
            .map(|i| if i < 1000 { 1.0 } else { 4.0 } * rng.gaussian())
            .collect();
        let rows: Vec<usize> = (0..n).collect();
        let spike = 500;
        residual[spike + 2] = 1e3;
        let w = local_inverse_spread(&residual, &dist, &rows, 8.0, 0.6);
        for (i, want) in [
            (300, 1.0),
            (700, 1.0),
            (1300, 1.0 / 16.0),
            (1700, 1.0 / 16.0),
        ] {
            assert!(
                (w[i] / want - 1.0).abs() < 0.35,
                "row {i}: {} vs {want}",
                w[i]
            );
        }
        assert!(
            (w[spike] - 1.0).abs() < 0.35,
            "beside the spike: {}",
            w[spike]
        );
        assert!(
            w[spike + 20] < 1e-3,
            "the spike within the window: {}",
            w[spike + 20]
        );
        let unused = local_inverse_spread(&residual, &dist, &rows[..10], 8.0, 0.6);
        assert!(unused[..10].iter().all(|&x| x > 0.0 && x.is_finite()));
        assert!(unused[10..].iter().all(|&x| x == 0.0));
    }

    #[test]
    fn weighted_wheel_rows_identify_a_stop_and_go_drive_the_unweighted_fit_refuses() {
        // The urban scenario's seed 6: stops and classes A–E. Unweighted, its roughest stretch
        // carries the fit and k_t's standard error exceeds the 15 % accepted; weighted by the
        // local spread of the error, every stretch counts and both wheel parameters are
        // determined to about 4 %, within 3 standard errors of the car.
        let car = VehicleConfig::preset("sedan").unwrap();
        let data = blind_drive(&car, "urban", 6);
        // At the old bar of 15 %: the default accepts this one (its k_t is 7 % off).
        let strict = SelfCalibSettings {
            max_rel_std_err: 0.15,
            ..SelfCalibSettings::default()
        };
        let plain = self_calibrate(&data, 200.0, &strict);
        assert!(
            matches!(plain, Err(SelfCalibError::Refused { reason: Refusal::NotDetermined, help, .. }) if help.contains("iv_weight_window_m")),
            "{plain:?}"
        );
        let settings = SelfCalibSettings {
            iv_weight_window_m: 10.0,
            ..SelfCalibSettings::default()
        };
        let id = self_calibrate(&data, 200.0, &settings).unwrap();
        let q = &car.quarter_car;
        for (param, e, want) in [("m_us", id.m_us, q.m_us_kg), ("k_t", id.k_t, q.k_t_n_per_m)] {
            assert!(e.rel_std_err() < 0.08, "{param}: {e:?}");
            assert!(
                (e.value - want).abs() < 3.0 * e.std_err,
                "{param}: {} vs {want}, {e:?}",
                e.value
            );
        }
        let bad = SelfCalibSettings {
            iv_weight_window_m: -1.0,
            ..SelfCalibSettings::default()
        };
        let err = self_calibrate(&data, 200.0, &bad).unwrap_err().to_string();
        assert!(err.contains("iv_weight_window_m"), "{err}");
    }

    #[test]
    fn a_speed_dropout_cuts_the_wheel_rows_that_would_reach_across_it() {
        // The calibration scenario drives 30 km/h: the 20.1 m the rows reach back (67 grid
        // steps of 0.3 m: the instruments' last lag, 6, its increment and the whitening's 60
        // taps) are 2.4 s, 482 rows at 200 Hz.
        let car = VehicleConfig::preset("sedan").unwrap();
        let data = blind_drive(&car, "calibration", 5);
        let st = SelfCalibSettings::default();
        let reach = reach_rows(&st);
        let whole = self_calibrate(&data, 200.0, &st).unwrap();
        let mut gapped = data.clone();
        let gap = 12_000..12_200;
        for s in &mut gapped[gap.clone()] {
            s.m.v_mps = f64::NAN;
        }
        let cut = self_calibrate(&gapped, 200.0, &st).unwrap();
        let lost = whole.wheel_rows - cut.wheel_rows;
        // Rows whose reach ends inside the gap go anyway; what tells the fix is the rows after
        // it: without the distance break they reached back over the lost 6.7 m as if the car
        // had stood still.
        assert!(
            lost as f64 >= gap.len() as f64 + 0.9 * reach,
            "{lost} rows lost for a {}-row dropout",
            gap.len()
        );
        assert!(lost as f64 <= gap.len() as f64 + 2.4 * reach, "{lost}");
        let rel = cut.k_t.value / whole.k_t.value - 1.0;
        assert!(rel.abs() < 0.05, "k_t moved {rel:+.3}");
    }

    #[test]
    fn pooled_drives_add_their_rows_and_never_reach_across() {
        let car = VehicleConfig::preset("sedan").unwrap();
        let data = blind_drive(&car, "calibration", 5);
        // 90 s of driving asked for: each 60 s half is too short alone, the two are enough.
        let st = SelfCalibSettings {
            min_moving_s: 90.0,
            ..SelfCalibSettings::default()
        };
        let (a, b) = data.split_at(data.len() / 2);
        let whole = self_calibrate(&data, 200.0, &st).unwrap();
        assert_eq!(reason(self_calibrate(a, 200.0, &st)), Refusal::TooShort);
        let pooled = self_calibrate_pooled(&[a, b], 200.0, &st).unwrap();
        // The halves' rows, less those that would reach back from b into a: the first 20.1 m
        // of b (67 grid steps), as at the start of any drive.
        let lost = (whole.wheel_rows - pooled.wheel_rows) as f64;
        let reach = reach_rows(&st);
        assert!(
            (0.9 * reach..=1.2 * reach).contains(&lost),
            "{lost} rows lost at the join, against a reach of {reach:.0}"
        );
        for (name, p, w) in [
            ("m_us", pooled.m_us, whole.m_us),
            ("k_t", pooled.k_t, whole.k_t),
        ] {
            let rel = p.value / w.value - 1.0;
            assert!(rel.abs() < 0.02, "{name}: pooled {p:?} against whole {w:?}");
        }
    }

    #[test]
    fn refuses_with_the_reason() {
        let car = VehicleConfig::preset("sedan").unwrap();
        let data = blind_drive(&car, "calibration", 7);
        let st = SelfCalibSettings::default();
        // Too short: 30 s.
        assert_eq!(
            reason(self_calibrate(&data[..6000], 200.0, &st)),
            Refusal::TooShort
        );
        // Every row spoilt the same way: the reason the drive is refused for.
        let refusal_when = |spoil: fn(&mut DriveSample)| {
            let mut spoilt = data.clone();
            spoilt.iter_mut().for_each(spoil);
            reason(self_calibrate(&spoilt, 200.0, &st))
        };
        type Spoil = fn(&mut DriveSample);
        let cases: [(&str, Spoil, Refusal); 4] = [
            (
                "damper force missing",
                |s| s.m.f_damper_n = f64::NAN,
                Refusal::DamperForceMissing,
            ),
            // The sensor reads nothing.
            (
                "damper force stuck",
                |s| s.m.f_damper_n = 12.0,
                Refusal::DamperForceConstant,
            ),
            (
                "a channel missing",
                |s| s.m.zdd_us_mps2 = f64::NAN,
                Refusal::MissingChannel,
            ),
            // The same drive at walking pace or below.
            ("creeping", |s| s.m.v_mps = 1.0, Refusal::SpeedTooLow),
        ];
        for (what, spoil, want) in cases {
            assert_eq!(refusal_when(spoil), want, "{what}");
        }
        // A flat road: the car stands still on its springs; only sensor noise.
        let mut spec = build_scenario("calibration", &car, 7).unwrap();
        spec.road.spatial = None;
        spec.road.temporal = None;
        let opts = SimulationOptions::noisy(SensorNoise::REALISTIC, 8);
        let flat = simulate(&spec, &car.quarter_car, &opts, None).unwrap();
        let err = self_calibrate(&flat.samples, 200.0, &st).unwrap_err();
        assert!(
            matches!(
                err,
                SelfCalibError::Refused {
                    reason: Refusal::TooSmooth,
                    ..
                }
            ),
            "{err}"
        );
        assert!(err.to_string().contains("road too smooth"), "{err}");
        assert!(err.to_string().contains("rougher road"), "{err}");
    }

    #[test]
    fn channels_out_of_step_or_of_another_scale_are_corrected_and_reported() {
        let car = VehicleConfig::preset("sedan").unwrap();
        let data = blind_drive(&car, "calibration", 7);
        let st = SelfCalibSettings::default();
        let clean = self_calibrate(&data, 200.0, &st).unwrap();
        assert!(clean.sensors.is_identity(), "{:?}", clean.sensors);
        // The corrected drive identifies the clean one's car: `ratio` is the force's scale
        // the masses and stiffnesses absorb. The wheel's tolerance is half its standard error
        // (a row lost at the drive's end moves the distance grid).
        let same_car = |id: &SelfCalibration, ratio: f64, what: &str| {
            for (got, want, tolerance) in [
                (id.m_s.value, clean.m_s.value, 0.01),
                (id.k_s.value, clean.k_s.value, 0.01),
                (
                    id.m_us.value,
                    clean.m_us.value,
                    0.5 * clean.m_us.rel_std_err(),
                ),
                (id.k_t.value, clean.k_t.value, 0.5 * clean.k_t.rel_std_err()),
            ] {
                assert!(
                    (got * ratio / want - 1.0).abs() < tolerance,
                    "{what}: {got} against {want}"
                );
            }
        };
        // Channel `read` of every row taken `lag` rows later than the others (earlier when
        // negative).
        type Read = fn(&mut DriveSample) -> &mut f64;
        let shifted = |read: Read, lag: i32| {
            let mut out = data.clone();
            for (k, row) in out.iter_mut().enumerate() {
                let j = k as i64 - i64::from(lag);
                *read(row) = match usize::try_from(j).ok().and_then(|j| data.get(j)) {
                    Some(s) => *read(&mut s.clone()),
                    None => f64::NAN,
                };
            }
            out
        };
        let cases: [(&str, Read, i32, SensorAlignment); 4] = [
            (
                "force late",
                |s| &mut s.m.f_damper_n,
                1,
                SensorAlignment {
                    f_damper_lag_samples: 1,
                    ..SensorAlignment::IDENTITY
                },
            ),
            (
                "force early",
                |s| &mut s.m.f_damper_n,
                -1,
                SensorAlignment {
                    f_damper_lag_samples: -1,
                    ..SensorAlignment::IDENTITY
                },
            ),
            (
                "wheel",
                |s| &mut s.m.zdd_us_mps2,
                2,
                SensorAlignment {
                    zdd_us_lag_samples: 2,
                    ..SensorAlignment::IDENTITY
                },
            ),
            (
                "body",
                |s| &mut s.m.zdd_s_mps2,
                1,
                SensorAlignment {
                    zdd_s_lag_samples: 1,
                    ..SensorAlignment::IDENTITY
                },
            ),
        ];
        for (what, read, lag, want) in cases {
            let id = self_calibrate(&shifted(read, lag), 200.0, &st)
                .unwrap_or_else(|e| panic!("{what}: {e}"));
            assert_eq!(id.sensors, want, "{what}");
            same_car(&id, 1.0, what);
        }
        // A deflection read on a linkage at a motion ratio of 0.7, its force at the damper:
        // rescaled, the car is the clean one's with every mass and stiffness over 0.7.
        let mut linkage = data.clone();
        for s in &mut linkage {
            s.m.z_def_m *= 0.7;
            s.m.f_damper_n /= 0.7;
        }
        let id = self_calibrate(&linkage, 200.0, &st).unwrap();
        assert!(
            (id.sensors.deflection_scale - 0.7).abs() < 0.005,
            "{:?}",
            id.sensors
        );
        same_car(&id, 0.7, "linkage");
        // Channels of the other sign, one or two at a time (two are told apart by the
        // positions), as a (z_def, z̈_s, z̈_us, F) sign pattern and the correction it needs.
        for (signs, want) in [
            ([1.0, -1.0, 1.0, 1.0], (1.0, -1, 1, 1)),
            ([1.0, 1.0, -1.0, 1.0], (1.0, 1, -1, 1)),
            ([1.0, 1.0, 1.0, -1.0], (1.0, 1, 1, -1)),
            ([-1.0, 1.0, 1.0, 1.0], (-1.0, 1, 1, 1)),
            ([-1.0, 1.0, 1.0, -1.0], (-1.0, 1, 1, -1)),
            ([1.0, -1.0, -1.0, 1.0], (1.0, -1, -1, 1)),
        ] {
            let mut reversed = data.clone();
            for s in &mut reversed {
                s.m.z_def_m *= signs[0];
                s.m.zdd_s_mps2 *= signs[1];
                s.m.zdd_us_mps2 *= signs[2];
                s.m.f_damper_n *= signs[3];
            }
            let what = format!("signs {signs:?}");
            let id =
                self_calibrate(&reversed, 200.0, &st).unwrap_or_else(|e| panic!("{what}: {e}"));
            let s = id.sensors;
            assert_eq!(
                (
                    s.deflection_scale.signum(),
                    s.zdd_s_sign,
                    s.zdd_us_sign,
                    s.f_damper_sign
                ),
                want,
                "{what}: {s:?}"
            );
            assert!(
                (s.deflection_scale.abs() - 1.0).abs() < 0.01,
                "{what}: {s:?}"
            );
            same_car(&id, 1.0, &what);
        }
        // A deflection in mm is refused by name.
        let mut millimetres = data.clone();
        for s in &mut millimetres {
            s.m.z_def_m *= 1000.0;
        }
        let r = self_calibrate(&millimetres, 200.0, &st);
        let text = r.as_ref().err().map(|e| e.to_string()).unwrap_or_default();
        assert_eq!(reason(r), Refusal::ChannelsDisagree, "{text}");
        assert!(text.contains("not mm or cm"), "{text}");
        // Constant offsets are no disagreement.
        let mut offset = data.clone();
        for s in &mut offset {
            s.m.z_def_m += 0.03;
            s.m.zdd_s_mps2 += 0.1;
            s.m.f_damper_n -= 20.0;
        }
        let id = self_calibrate(&offset, 200.0, &st).unwrap();
        assert!(id.sensors.is_identity(), "{:?}", id.sensors);
    }

    #[test]
    fn channels_still_out_of_step_once_corrected_are_refused_by_name() {
        let late_force = ChannelAgreement {
            scale: 1.0,
            kinematic_residual: 0.005,
            signs: [1.0; 3],
            lags: [0, 0, 1],
            residual_share: [1.0, 1.0, 0.002],
        };
        let text = check_lags(&late_force, 200.0).unwrap_err().to_string();
        assert!(
            text.contains("f_damper is 1 sample(s) (5.0 ms) late"),
            "{text}"
        );
        // A lag that fits only a little better is no lag.
        let unsure = ChannelAgreement {
            residual_share: [1.0, 1.0, 0.5],
            ..late_force
        };
        check_lags(&unsure, 200.0).unwrap();
        let off_scale = ChannelAgreement {
            scale: 0.8,
            kinematic_residual: 0.005,
            signs: [1.0; 3],
            lags: [0; 3],
            residual_share: [1.0; 3],
        };
        let text = check_scale(&off_scale).unwrap_err().to_string();
        assert!(text.contains("0.800 × (z̈_s − z̈_us)"), "{text}");
    }

    #[test]
    fn physical_ranges_refuse_a_car_that_is_not_one() {
        let mut p = VehicleConfig::preset("sedan").unwrap().quarter_car;
        check_physical(&p).unwrap();
        p.m_us_kg = 0.8 * p.m_s_kg;
        let err = check_physical(&p).unwrap_err();
        assert!(err.to_string().contains("m_us/m_s"), "{err}");
        let mut p = VehicleConfig::preset("inove").unwrap().quarter_car;
        check_physical(&p).unwrap();
        p.k_t_n_per_m = p.k_s_n_per_m;
        assert!(
            check_physical(&p)
                .unwrap_err()
                .to_string()
                .contains("k_t/k_s")
        );
    }
}
