//! Least-squares ARX identification of G_y = z^-d B/A (eqs. 1–2, Section III), ARX simulation,
//! the paper's printed model, and an exact discretisation of a physical quarter car.
//!
//! The regression is the paper's equation-error form (Section III)
//!
//! ```text
//! y(k) + a1 y(k−1) + … + a_nA y(k−nA) = b1 u(k−d−1) + … + b_nB u(k−d−nB) + η(k)
//! ```
//!
//! Design choices and their reasons:
//! - **Pre-filter** (docs/paper.md #13): plain least squares is biased when y carries sensor noise
//!   (η is then coloured by A). Both u and y go through the *same* Butterworth low-pass
//!   (default 4th order, 10 Hz) before the fit; a common LTI filter leaves the ARX relation
//!   intact and removes the out-of-band noise that causes the bias. Each run of finite samples
//!   is filtered separately, starting in the steady state of its first sample, and the first
//!   rows of a run are dropped until the filter's slowest pole has decayed by e^-14 (so the
//!   start-up transient does not enter the fit).
//! - **Missing samples**: a sample where u or y is non-finite is counted and splits the data;
//!   every regression row that would touch it is skipped.
//! - **Solver**: QR of the column-scaled regressor matrix, then an SVD of the small triangular
//!   factor, truncated at a relative singular value of 1e-10. An over-parameterised model on
//!   clean data (e.g. nA = 5 on a 4th-order car) is then solved with the minimum-norm solution
//!   instead of failing; [`ArxFit::effective_rank`] reports it.
//! - **Fit %** is 100·(1 − ‖y − ŷ‖/‖y − ȳ‖) with ŷ *simulated* from u alone (not the one-step
//!   prediction, which always looks good), on the raw, unfiltered signals. One simulation runs
//!   over the whole record, starting in the steady state of the first input (initialising it
//!   from measured, noisy outputs instead excites the model's free response: A is a strong
//!   high-pass at 200 Hz); the held-out part, the last `holdout_fraction` of the record, is
//!   therefore scored long after the start-up transient. A missing u is held at its last
//!   finite value and a missing y is left out of the norms.
//! - **Stability**: an identified model with a pole on or outside the unit circle is refused;
//!   the observer would run an unstable simulation of it (eq. 9).

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use crate::dsp::expm::expm;
use crate::dsp::filters::ButterworthLowpass;
use crate::dsp::poly::{self, C64};
use crate::error::{EstimatorError, Result, check_range};
use crate::model::{ArxModel, OutputSignal};
use crate::vehicle::QuarterCarParams;

/// Highest order accepted for nA, nB and d.
pub const MAX_ARX_ORDER: usize = 16;

/// The low-pass applied to u and y before the fit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Prefilter {
    /// Butterworth order, 1..=8.
    pub order: usize,
    /// −3 dB cutoff, Hz (below half the sample rate).
    pub cutoff_hz: f64,
}

/// Settings of [`identify_arx`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ArxSettings {
    /// nA, order of A (1..=16). Default 5 as in the paper's Fig. 4.
    pub n_a: usize,
    /// nB, order of B (1..=16). Default 5.
    pub n_b: usize,
    /// Extra delay d, samples (0..=16). Default 0 (the paper: "in this case d = 0").
    pub d: usize,
    /// Common low-pass on u and y before the fit; default 4th order at 10 Hz (docs/paper.md #13).
    pub prefilter: Option<Prefilter>,
    /// Fraction of the data (at the end) held out for the fit score, 0.05..=0.9. Default 0.3.
    pub holdout_fraction: f64,
    /// Which signal y is (recorded in the model). Default z_def + z_us.
    pub output: OutputSignal,
}

impl Default for ArxSettings {
    fn default() -> Self {
        ArxSettings {
            n_a: 5,
            n_b: 5,
            d: 0,
            prefilter: Some(Prefilter {
                order: 4,
                cutoff_hz: 10.0,
            }),
            holdout_fraction: 0.3,
            output: OutputSignal::default(),
        }
    }
}

impl ArxSettings {
    /// Checks every field, naming the first bad one.
    pub fn validate(&self) -> Result<()> {
        let max = MAX_ARX_ORDER as f64;
        check_range("n_a", self.n_a as f64, 1.0, max, "1 ..= 16")?;
        check_range("n_b", self.n_b as f64, 1.0, max, "1 ..= 16")?;
        check_range("d", self.d as f64, 0.0, max, "0 ..= 16")?;
        check_range(
            "holdout_fraction",
            self.holdout_fraction,
            0.05,
            0.9,
            "0.05 ..= 0.9",
        )?;
        if let Some(pf) = self.prefilter {
            check_range("prefilter.order", pf.order as f64, 1.0, 8.0, "1 ..= 8")?;
            check_range(
                "prefilter.cutoff_hz",
                pf.cutoff_hz,
                1e-6,
                f64::MAX,
                "> 0 Hz and below half the sample rate",
            )?;
        }
        Ok(())
    }
}

/// Result of [`identify_arx`].
#[derive(Debug, Clone, PartialEq)]
pub struct ArxFit {
    /// The identified model (its `fit_percent` is the held-out fit).
    pub model: ArxModel,
    /// Simulation fit on the held-out part, %.
    pub fit_percent_holdout: f64,
    /// Simulation fit on the training part, %.
    pub fit_percent_train: f64,
    /// Poles (roots of A) in the z-plane, (re, im).
    pub poles: Vec<(f64, f64)>,
    /// Zeros (finite roots of B) in the z-plane, (re, im).
    pub zeros: Vec<(f64, f64)>,
    /// Regression rows used.
    pub rows: usize,
    /// Samples with a non-finite u or y (skipped).
    pub non_finite_samples: usize,
    /// Numerical rank of the regression (nA + nB when fully excited and not over-parameterised).
    pub effective_rank: usize,
}

/// Identifies an ARX model from road input `u` and output `y` sampled at `sample_rate_hz`.
///
/// See the module docs for the method. Errors: bad settings ([`EstimatorError::OutOfRange`]),
/// too few usable rows ([`EstimatorError::NotEnoughData`]), an unstable result
/// ([`EstimatorError::UnstableModel`]).
pub fn identify_arx(
    u: &[f64],
    y: &[f64],
    sample_rate_hz: f64,
    settings: &ArxSettings,
) -> Result<ArxFit> {
    settings.validate()?;
    check_range("sample_rate_hz", sample_rate_hz, 1e-3, 1e9, "> 0 Hz")?;
    if u.len() != y.len() {
        return Err(EstimatorError::NotEnoughData(format!(
            "u has {} samples but y has {}",
            u.len(),
            y.len()
        )));
    }
    let filter = match settings.prefilter {
        Some(pf) => Some(ButterworthLowpass::design(
            pf.order,
            pf.cutoff_hz,
            sample_rate_hz,
        )?),
        None => None,
    };
    let (n_a, n_b, d) = (settings.n_a, settings.n_b, settings.d);
    let max_lag = n_a.max(n_b + d);
    let settle = match (&filter, settings.prefilter) {
        (Some(_), Some(pf)) => {
            let slowest = std::f64::consts::TAU
                * pf.cutoff_hz
                * (std::f64::consts::PI / (2.0 * pf.order as f64)).sin();
            (14.0 * sample_rate_hz / slowest).ceil() as usize
        }
        _ => 0,
    };
    let n = u.len();
    let n_train = ((1.0 - settings.holdout_fraction) * n as f64).floor() as usize;
    let finite: Vec<bool> = u
        .iter()
        .zip(y)
        .map(|(a, b)| a.is_finite() && b.is_finite())
        .collect();
    let non_finite_samples = finite.iter().filter(|f| !**f).count();

    // Filtered training signals, run by run.
    let (uf, yf) = prefiltered(&u[..n_train], &y[..n_train], &finite[..n_train], &filter);
    let n_par = n_a + n_b;
    let mut rows: Vec<usize> = Vec::new();
    let mut run_start = 0usize;
    for (k, &ok) in finite[..n_train].iter().enumerate() {
        if !ok {
            run_start = k + 1;
            continue;
        }
        if k >= run_start + max_lag + settle {
            rows.push(k);
        }
    }
    if rows.len() < 2 * n_par + 10 {
        return Err(EstimatorError::NotEnoughData(format!(
            "{} usable regression rows for {} parameters (need at least {}); \
             provide a longer record with fewer gaps",
            rows.len(),
            n_par,
            2 * n_par + 10
        )));
    }
    let mut phi = DMatrix::<f64>::zeros(rows.len(), n_par);
    let mut target = DVector::<f64>::zeros(rows.len());
    for (r, &k) in rows.iter().enumerate() {
        for i in 0..n_a {
            phi[(r, i)] = -yf[k - 1 - i];
        }
        for j in 0..n_b {
            phi[(r, n_a + j)] = uf[k - d - 1 - j];
        }
        target[r] = yf[k];
    }
    let (theta, effective_rank) = least_squares(phi, target)?;
    let mut a = vec![1.0];
    a.extend((0..n_a).map(|i| theta[i]));
    let mut b = vec![0.0];
    b.extend((0..n_b).map(|j| theta[n_a + j]));
    let mut model = ArxModel {
        a,
        b,
        d,
        sample_rate_hz,
        output: settings.output,
        fit_percent: None,
    };
    let poles = poly::roots(&model.a)?;
    let max_mod = poles.iter().map(|z| z.norm()).fold(0.0, f64::max);
    if max_mod >= 1.0 || !max_mod.is_finite() {
        return Err(EstimatorError::UnstableModel {
            max_pole_modulus: max_mod,
            detail: format!(
                "identified ARX(nA={n_a}, nB={n_b}, d={d}) is unstable; try lower orders, a \
                 longer record with richer excitation (several road classes/speeds), or a \
                 lower prefilter cutoff"
            ),
        });
    }
    let zeros = poly::roots(&model.b)?;
    // One free-running simulation over the whole record (from the steady state of u[0]): the
    // held-out part is scored after the start-up transient has died away.
    let y_sim = simulate_inner(&model, u, true);
    let burn = max_lag.min(n_train);
    let fit_percent_train = fit_percent(&y[burn..n_train], &y_sim[burn..n_train]);
    let fit_percent_holdout = fit_percent(&y[n_train..], &y_sim[n_train..]);
    model.fit_percent = Some(fit_percent_holdout);
    let pair = |z: &C64| (z.re, z.im);
    Ok(ArxFit {
        model,
        fit_percent_holdout,
        fit_percent_train,
        poles: poles.iter().map(pair).collect(),
        zeros: zeros.iter().map(pair).collect(),
        rows: rows.len(),
        non_finite_samples,
        effective_rank,
    })
}

/// u and y low-pass filtered run by run (restarted after every non-finite sample).
fn prefiltered(
    u: &[f64],
    y: &[f64],
    finite: &[bool],
    filter: &Option<ButterworthLowpass>,
) -> (Vec<f64>, Vec<f64>) {
    let Some(f) = filter else {
        return (u.to_vec(), y.to_vec());
    };
    let mut uf = vec![0.0; u.len()];
    let mut yf = vec![0.0; y.len()];
    let mut su = None;
    let mut sy = None;
    for k in 0..u.len() {
        if !finite[k] {
            su = None;
            sy = None;
            continue;
        }
        let stu = su.get_or_insert_with(|| f.steady_state(u[k]));
        uf[k] = f.process(stu, u[k]);
        let sty = sy.get_or_insert_with(|| f.steady_state(y[k]));
        yf[k] = f.process(sty, y[k]);
    }
    (uf, yf)
}

/// Least squares min ‖Φθ − t‖ via QR then a truncated SVD of R; returns θ and the rank.
fn least_squares(mut phi: DMatrix<f64>, target: DVector<f64>) -> Result<(DVector<f64>, usize)> {
    let n_par = phi.ncols();
    let mut scale = vec![1.0; n_par];
    for (j, s) in scale.iter_mut().enumerate() {
        let norm = phi.column(j).norm();
        if norm > 0.0 && norm.is_finite() {
            *s = 1.0 / norm;
        }
    }
    for (j, &s) in scale.iter().enumerate() {
        phi.column_mut(j).scale_mut(s);
    }
    let qr = phi.qr();
    let mut qty = target;
    qr.q_tr_mul(&mut qty);
    let r = qr.r();
    let rhs = qty.rows(0, n_par).into_owned();
    let svd = r.svd(true, true);
    let smax = svd.singular_values.max();
    if !(smax > 0.0 && smax.is_finite()) {
        return Err(EstimatorError::NotEnoughData(
            "the regressors are all zero: no excitation in u and y".into(),
        ));
    }
    let tol = 1e-10 * smax;
    let rank = svd.singular_values.iter().filter(|&&s| s > tol).count();
    let mut theta = svd
        .solve(&rhs, tol)
        .map_err(|e| EstimatorError::Numerical(format!("ARX least squares: {e}")))?;
    for (j, &s) in scale.iter().enumerate() {
        theta[j] *= s;
    }
    if theta.iter().any(|x| !x.is_finite()) {
        return Err(EstimatorError::Numerical(
            "ARX least squares produced non-finite parameters".into(),
        ));
    }
    Ok((theta, rank))
}

/// Simulates the model from `u`, starting in the steady state of `u[0]` when `from_steady`
/// (the past inputs equal u[0], the past outputs G(1)·u[0]) and from rest otherwise. A
/// non-finite u is held at the last finite value (0 before the first).
fn simulate_inner(model: &ArxModel, u: &[f64], from_steady: bool) -> Vec<f64> {
    let (a, b, d) = (&model.a, &model.b, model.d);
    let u0 = match u.iter().find(|x| x.is_finite()) {
        Some(&x) if from_steady => x,
        _ => 0.0,
    };
    let g = model.dc_gain();
    let y0 = if from_steady && g.is_finite() {
        g * u0
    } else {
        0.0
    };
    let mut u_clean = vec![0.0; u.len()];
    let mut last = u0;
    for (k, &x) in u.iter().enumerate() {
        if x.is_finite() {
            last = x;
        }
        u_clean[k] = last;
    }
    let mut y_hat = vec![0.0; u.len()];
    for k in 0..u.len() {
        let mut acc = 0.0;
        for (i, &ai) in a.iter().enumerate().skip(1) {
            acc -= ai * if k >= i { y_hat[k - i] } else { y0 };
        }
        for (j, &bj) in b.iter().enumerate().skip(1) {
            acc += bj * if k >= j + d { u_clean[k - j - d] } else { u0 };
        }
        y_hat[k] = acc;
    }
    y_hat
}

/// Simulates y = z^-d B/A · u from rest (zero initial conditions). A non-finite u is held at the
/// last finite value (0 before the first).
pub fn simulate_arx(model: &ArxModel, u: &[f64]) -> Vec<f64> {
    simulate_inner(model, u, false)
}

/// Fit in %: 100·(1 − ‖y − ŷ‖/‖y − ȳ‖) over the pairs where both are finite. Returns 100 for a
/// perfect match of a constant y and 0 when y is constant but not matched (no NaN).
pub fn fit_percent(y: &[f64], y_hat: &[f64]) -> f64 {
    let pairs = || {
        y.iter()
            .zip(y_hat)
            .filter(|(a, b)| a.is_finite() && b.is_finite())
    };
    let count = pairs().count();
    if count == 0 {
        return 0.0;
    }
    let mean = pairs().map(|(a, _)| a).sum::<f64>() / count as f64;
    let num = pairs().map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt();
    let den = pairs()
        .map(|(a, _)| (a - mean) * (a - mean))
        .sum::<f64>()
        .sqrt();
    if den > 0.0 {
        let f = 100.0 * (1.0 - num / den);
        if f.is_finite() { f } else { f64::MIN }
    } else if num == 0.0 {
        100.0
    } else {
        0.0
    }
}

/// Poles of the model (roots of A in the z-plane), (re, im); empty if they cannot be computed.
pub fn model_poles(model: &ArxModel) -> Vec<(f64, f64)> {
    poly::roots(&model.a)
        .map(|r| r.iter().map(|z| (z.re, z.im)).collect())
        .unwrap_or_default()
}

/// Largest pole modulus; +∞ if the poles cannot be computed (treat as unstable).
pub fn max_pole_modulus(model: &ArxModel) -> f64 {
    poly::max_root_modulus(&model.a).unwrap_or(f64::INFINITY)
}

/// The model printed in the caption of the paper's Fig. 4 (nA = nB = 5, d = 0, 200 Hz).
///
/// **Do not use it as a default**: as printed it is unstable (a pole pair at |z| ≈ 1.06 near
/// 7.6 Hz), its static gain is ≈ 0 (B has a zero near z = 1, while z_s/z_r needs gain 1) and
/// it has a zero outside the unit circle (docs/paper.md #12; the coefficients are rounded to three
/// decimals, which this sensitive a polynomial cannot survive). Kept for documentation and tests.
pub fn paper_fig4_model() -> ArxModel {
    ArxModel {
        a: vec![1.0, -4.678, 8.915, -8.648, 4.272, -0.860],
        b: vec![0.0, 0.045, -0.080, -0.013, 0.091, -0.043],
        d: 0,
        sample_rate_hz: 200.0,
        output: OutputSignal::DeflectionPlusUnsprung,
        fit_percent: None,
    }
}

/// Continuous state space of the two-mass quarter car, x = [z_s, z_us, ż_s, ż_us], input z_r,
/// output z_s (= z_def + z_us, so both [`OutputSignal`]s are the same signal).
fn quarter_car_state_space(p: &QuarterCarParams, c: f64) -> (DMatrix<f64>, DVector<f64>) {
    let (ms, mus, ks, kt) = (p.m_s_kg, p.m_us_kg, p.k_s_n_per_m, p.k_t_n_per_m);
    let a = DMatrix::from_row_slice(
        4,
        4,
        &[
            0.0,
            0.0,
            1.0,
            0.0,
            0.0,
            0.0,
            0.0,
            1.0,
            -ks / ms,
            ks / ms,
            -c / ms,
            c / ms,
            ks / mus,
            -(ks + kt) / mus,
            c / mus,
            -c / mus,
        ],
    );
    let b = DVector::from_column_slice(&[0.0, 0.0, 0.0, kt / mus]);
    (a, b)
}

/// Exact zero-order-hold discretisation of the quarter car's z_s/z_r at damping
/// `c_ns_per_m`, as a 4th-order ARX model (b0 = 0, d = 0).
///
/// Ad, Bd come from the exponential of the augmented matrix [[A, B], [0, 0]]·T; the transfer
/// function C(zI − Ad)⁻¹Bd is det(zI − Ad) over C·adj(zI − Ad)·Bd, both from the
/// Faddeev–LeVerrier recursion (the adjugate form avoids subtracting two nearly equal
/// characteristic polynomials). Lets a preset car run the paper's observer without an
/// identification.
///
/// Caveat: ZOH models a piecewise-constant road. A smooth road sampled at fs is, for this
/// model, half a sample early, so an observer built on it estimates the road with a phase
/// error of π·f/fs (≈ 11 % NRMSE on the simulator's 7 Hz sine drive at 200 Hz, against ≈ 4 %
/// with a model identified from the simulator's data by [`identify_arx`]).
pub fn arx_from_quarter_car(
    params: &QuarterCarParams,
    c_ns_per_m: f64,
    sample_rate_hz: f64,
    output: OutputSignal,
) -> Result<ArxModel> {
    params.validate()?;
    check_range("c_ns_per_m", c_ns_per_m, 0.0, 1e7, "0 .. 1e7 N·s/m")?;
    check_range("sample_rate_hz", sample_rate_hz, 1.0, 1e6, "1 .. 1e6 Hz")?;
    let (ac, bc) = quarter_car_state_space(params, c_ns_per_m);
    let t = 1.0 / sample_rate_hz;
    let mut aug = DMatrix::<f64>::zeros(5, 5);
    aug.view_mut((0, 0), (4, 4)).copy_from(&(&ac * t));
    aug.view_mut((0, 4), (4, 1)).copy_from(&(&bc * t));
    let e = expm(&aug);
    let ad = e.view((0, 0), (4, 4)).into_owned();
    let bd = e.view((0, 4), (4, 1)).into_owned();
    // Faddeev–LeVerrier: M_1 = I, c_{n-1} = −tr(A M_1); M_k = A M_{k−1} + c_{n−k+1} I,
    // c_{n−k} = −tr(A M_k)/k; adj(zI − A) = Σ_k M_k z^{n−k}.
    let n = 4;
    let mut a_poly = vec![1.0];
    let mut b_poly = vec![0.0];
    let mut mk = DMatrix::<f64>::identity(n, n);
    for k in 1..=n {
        if k > 1 {
            let c_prev = a_poly[k - 1];
            mk = &ad * &mk + DMatrix::<f64>::identity(n, n) * c_prev;
        }
        b_poly.push((mk.row(0) * &bd)[(0, 0)]);
        let c = -(&ad * &mk).trace() / k as f64;
        a_poly.push(c);
    }
    if a_poly.iter().chain(&b_poly).any(|x| !x.is_finite()) {
        return Err(EstimatorError::Numerical(
            "quarter-car discretisation produced non-finite coefficients".into(),
        ));
    }
    Ok(ArxModel {
        a: a_poly,
        b: b_poly,
        d: 0,
        sample_rate_hz,
        output,
        fit_percent: None,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::sim::rng::Rng;
    use crate::vehicle::VehicleConfig;

    fn test_model() -> ArxModel {
        // Poles 0.9 e^{±j0.2}, 0.7 e^{±j0.9}; B with a zero inside the circle.
        let a = poly::from_roots(&[
            C64::from_polar(0.9, 0.2),
            C64::from_polar(0.9, -0.2),
            C64::from_polar(0.7, 0.9),
            C64::from_polar(0.7, -0.9),
        ]);
        ArxModel {
            a,
            b: vec![0.0, 0.05, 0.03, -0.01, 0.002],
            d: 0,
            sample_rate_hz: 200.0,
            output: OutputSignal::default(),
            fit_percent: None,
        }
    }

    fn white(seed: u64, n: usize) -> Vec<f64> {
        let mut r = Rng::new(seed);
        (0..n).map(|_| r.gaussian()).collect()
    }

    #[test]
    fn recovers_noise_free_model_with_and_without_prefilter() {
        let m = test_model();
        let u = white(1, 6000);
        let y = simulate_arx(&m, &u);
        for prefilter in [None, ArxSettings::default().prefilter] {
            let s = ArxSettings {
                n_a: 4,
                n_b: 4,
                prefilter,
                ..ArxSettings::default()
            };
            let fit = identify_arx(&u, &y, 200.0, &s).unwrap();
            for (got, want) in fit.model.a.iter().zip(&m.a) {
                assert!((got - want).abs() < 1e-6, "{prefilter:?} a {got} vs {want}");
            }
            for (got, want) in fit.model.b.iter().zip(&m.b) {
                assert!((got - want).abs() < 1e-6, "{prefilter:?} b {got} vs {want}");
            }
            assert!(
                fit.fit_percent_holdout > 99.99,
                "{}",
                fit.fit_percent_holdout
            );
            assert_eq!(fit.effective_rank, 8);
            assert_eq!(fit.poles.len(), 4);
        }
    }

    #[test]
    fn least_squares_matches_independent_svd_solve() {
        // Noisy data so that the LS solution is not trivially the true model.
        let m = test_model();
        let u = white(2, 3000);
        let mut y = simulate_arx(&m, &u);
        let mut r = Rng::new(3);
        for v in y.iter_mut() {
            *v += 0.05 * r.gaussian();
        }
        let s = ArxSettings {
            n_a: 4,
            n_b: 4,
            prefilter: None,
            holdout_fraction: 0.05,
            ..ArxSettings::default()
        };
        let fit = identify_arx(&u, &y, 200.0, &s).unwrap();
        let n_train = ((1.0 - 0.05) * 3000.0_f64).floor() as usize;
        let rows: Vec<usize> = (4..n_train).collect();
        let mut phi = DMatrix::<f64>::zeros(rows.len(), 8);
        let mut t = DVector::<f64>::zeros(rows.len());
        for (r, &k) in rows.iter().enumerate() {
            for i in 0..4 {
                phi[(r, i)] = -y[k - 1 - i];
                phi[(r, 4 + i)] = u[k - 1 - i];
            }
            t[r] = y[k];
        }
        let reference = phi.svd(true, true).solve(&t, 1e-14).unwrap();
        for i in 0..4 {
            assert!((fit.model.a[1 + i] - reference[i]).abs() < 1e-10);
            assert!((fit.model.b[1 + i] - reference[4 + i]).abs() < 1e-10);
        }
    }

    /// Road-like input: low-passed white noise, cm scale.
    fn road(seed: u64, n: usize) -> Vec<f64> {
        let lp = ButterworthLowpass::design(2, 4.0, 200.0).unwrap();
        lp.filter_slice(&white(seed, n))
            .iter()
            .map(|x| 0.03 * x)
            .collect()
    }

    #[test]
    fn prefiltered_fit_survives_sensor_noise_and_gaps() {
        let car = VehicleConfig::preset("sedan").unwrap().quarter_car;
        let m = arx_from_quarter_car(&car, 1500.0, 200.0, OutputSignal::default()).unwrap();
        let u = road(4, 24_000);
        let y_clean = simulate_arx(&m, &u);
        let mut r = Rng::new(5);
        let mut y: Vec<f64> = y_clean.iter().map(|v| v + 1e-4 * r.gaussian()).collect();
        let mut u_meas: Vec<f64> = u.iter().map(|v| v + 1e-4 * r.gaussian()).collect();
        y[1000] = f64::NAN;
        u_meas[5000] = f64::INFINITY;
        let s = ArxSettings {
            n_a: 4,
            n_b: 4,
            ..ArxSettings::default()
        };
        let fit = identify_arx(&u_meas, &y, 200.0, &s).unwrap();
        assert_eq!(fit.non_finite_samples, 2);
        assert!(
            fit.fit_percent_holdout > 95.0,
            "{}",
            fit.fit_percent_holdout
        );
        assert!(
            (fit.model.dc_gain() - 1.0).abs() < 0.05,
            "{}",
            fit.model.dc_gain()
        );
        // Default orders (5/5) on the same data: still a usable, stable model.
        let fit5 = identify_arx(&u_meas, &y, 200.0, &ArxSettings::default()).unwrap();
        assert!(
            fit5.fit_percent_holdout > 95.0,
            "{}",
            fit5.fit_percent_holdout
        );
        assert!(max_pole_modulus(&fit5.model) < 1.0);
    }

    #[test]
    fn settings_and_data_errors_name_the_problem() {
        let bad = ArxSettings {
            n_a: 0,
            ..ArxSettings::default()
        };
        assert!(matches!(
            bad.validate(),
            Err(EstimatorError::OutOfRange { name: "n_a", .. })
        ));
        let bad = ArxSettings {
            holdout_fraction: 1.0,
            ..ArxSettings::default()
        };
        assert!(matches!(
            bad.validate(),
            Err(EstimatorError::OutOfRange {
                name: "holdout_fraction",
                ..
            })
        ));
        let u = white(9, 30);
        assert!(matches!(
            identify_arx(&u, &u, 200.0, &ArxSettings::default()),
            Err(EstimatorError::NotEnoughData(_))
        ));
        assert!(identify_arx(&u, &u[..10], 200.0, &ArxSettings::default()).is_err());
    }

    #[test]
    fn unstable_identification_is_refused() {
        // Data from an unstable (growing) system: y(k) = 1.02 y(k−1) + u(k−1).
        let u = white(11, 600);
        let mut y = vec![0.0; 600];
        for k in 1..600 {
            y[k] = 1.02 * y[k - 1] + u[k - 1];
        }
        let s = ArxSettings {
            n_a: 1,
            n_b: 1,
            prefilter: None,
            ..ArxSettings::default()
        };
        match identify_arx(&u, &y, 200.0, &s) {
            Err(EstimatorError::UnstableModel {
                max_pole_modulus,
                detail,
            }) => {
                assert!((max_pole_modulus - 1.02).abs() < 1e-6);
                assert!(detail.contains("lower orders"), "{detail}");
            }
            other => panic!("expected UnstableModel, got {other:?}"),
        }
    }

    #[test]
    fn paper_fig4_model_is_unstable_with_zero_dc_gain() {
        let m = paper_fig4_model();
        let rho = max_pole_modulus(&m);
        assert!((rho - 1.06).abs() < 0.02, "max |pole| = {rho}");
        // The unstable pair sits near 7.6 Hz.
        let worst = model_poles(&m)
            .into_iter()
            .max_by(|a, b| a.0.hypot(a.1).total_cmp(&b.0.hypot(b.1)))
            .unwrap();
        let f = worst.1.atan2(worst.0).abs() / std::f64::consts::TAU * 200.0;
        assert!((f - 7.6).abs() < 0.5, "{f} Hz");
        let b1: f64 = m.b.iter().sum();
        assert!(b1.abs() < 1e-9, "B(1) = {b1}");
        let zeros = poly::roots(&m.b).unwrap();
        assert!(zeros.iter().any(|z| (z - C64::new(1.0, 0.0)).norm() < 1e-3));
        assert!(zeros.iter().any(|z| z.norm() > 1.0));
    }

    /// Analytic z_s/z_r of the two-mass model.
    fn continuous_response(p: &QuarterCarParams, c: f64, f_hz: f64) -> C64 {
        let s = C64::new(0.0, std::f64::consts::TAU * f_hz);
        let (ms, mus, ks, kt) = (p.m_s_kg, p.m_us_kg, p.k_s_n_per_m, p.k_t_n_per_m);
        let susp = s * c + ks;
        let den = (s * s * ms + susp) * (s * s * mus + susp + kt) - susp * susp;
        susp * kt / den
    }

    #[test]
    fn quarter_car_discretisation_matches_continuous_model() {
        for name in ["sedan", "inove"] {
            let car = VehicleConfig::preset(name).unwrap().quarter_car;
            let c = car.c_nominal_ns_per_m;
            let m = arx_from_quarter_car(&car, c, 200.0, OutputSignal::default()).unwrap();
            assert_eq!(m.a.len(), 5);
            assert_eq!(m.b.len(), 5);
            assert_eq!(m.b[0], 0.0);
            assert!((m.dc_gain() - 1.0).abs() < 1e-8, "{name}: {}", m.dc_gain());
            assert!(max_pole_modulus(&m) < 1.0);
            for &f in &[0.2, 0.5, 1.0, 2.0, 4.0] {
                let gd = poly::eval_at_freq(&m.b, f, 200.0) / poly::eval_at_freq(&m.a, f, 200.0);
                let gc = continuous_response(&car, c, f);
                let rel = (gd.norm() - gc.norm()).abs() / gc.norm();
                assert!(
                    rel < 0.01,
                    "{name} {f} Hz: |Gd| {} vs |Gc| {}",
                    gd.norm(),
                    gc.norm()
                );
                // ZOH adds a half-sample delay.
                let dphi = (gd / gc).arg() + std::f64::consts::PI * f / 200.0;
                assert!(dphi.abs() < 0.01, "{name} {f} Hz: phase {dphi}");
            }
            // Poles are exp(λT) of the continuous eigenvalues: |z| matches |e^{Re λ T}|.
            let (body, wheel) = car.natural_frequencies_hz();
            let mut freqs: Vec<f64> = model_poles(&m)
                .iter()
                .map(|(re, im)| C64::new(*re, *im).ln().norm() * 200.0 / std::f64::consts::TAU)
                .collect();
            freqs.sort_by(f64::total_cmp);
            // Damped natural frequencies are of the order of the undamped ones.
            assert!(
                (freqs[0] / body - 1.0).abs() < 0.5,
                "{name}: {freqs:?} vs {body}"
            );
            assert!(
                (freqs[3] / wheel - 1.0).abs() < 0.5,
                "{name}: {freqs:?} vs {wheel}"
            );
        }
    }
}
/// The pre-filter's effect on a noisy calibration drive made by the simulator in the test.
#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
pub(crate) mod simulated_drive_tests {
    use super::*;
    use crate::sim::quarter_car::{SimulationOptions, simulate};
    use crate::sim::scenario::build_scenario;
    use crate::vehicle::{SensorNoise, VehicleConfig};

    /// (u, y) of scenario `name` driven by the sedan: u the true road, y = z_def + z_us (the
    /// observer's default output), with the given sensor noise.
    pub(crate) fn drive(name: &str, seed: u64, noise: SensorNoise) -> (Vec<f64>, Vec<f64>) {
        let car = VehicleConfig::preset("sedan").unwrap();
        let spec = build_scenario(name, &car, seed).unwrap();
        let opts = SimulationOptions::noisy(noise, seed + 1);
        let d = simulate(&spec, &car.quarter_car, &opts, None).unwrap();
        d.samples
            .iter()
            .map(|s| (s.z_r_true_m.unwrap(), s.m.z_def_m + s.m.z_us_m))
            .unzip()
    }

    #[test]
    fn noisy_calibration_drive_fits_well_with_prefilter_only() {
        for seed in [3, 17] {
            let (u, y) = drive("calibration", seed, SensorNoise::REALISTIC);
            let with = identify_arx(&u, &y, 200.0, &ArxSettings::default()).unwrap();
            let without = identify_arx(
                &u,
                &y,
                200.0,
                &ArxSettings {
                    prefilter: None,
                    ..ArxSettings::default()
                },
            )
            .unwrap();
            assert!(
                with.fit_percent_holdout > 98.0,
                "seed {seed}: {}",
                with.fit_percent_holdout
            );
            assert!(
                without.fit_percent_holdout < with.fit_percent_holdout - 5.0,
                "seed {seed}: {} vs {}",
                without.fit_percent_holdout,
                with.fit_percent_holdout
            );
        }
    }
}
