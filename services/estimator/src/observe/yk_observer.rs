//! The paper's Youla–Kučera (Q-parametrisation) adaptive road observer, Section II-A,
//! eqs. (3)–(17).
//!
//! # The algorithm as implemented
//!
//! Nothing is controlled on the car, so the "closed loop" of Fig. 1 is a *virtual* loop around
//! the identified model G_y = z^-d B/A (docs/paper.md #1, after Landau et al. 2005): the estimate û
//! plays the part of the control input, ŷ = z^-d B/A · û is the model's response to it and
//! the central controller (R0, S0) closes the loop with the poles P = A·S0 + z^-d B·R0
//! (eq. 3). Per sample k, with y(k) the measured output (`model.output`, default z_def + z_us):
//!
//! ```text
//! ŷ(k)  = z^-d B/A · û(k)                              model simulation      (eq. 9)
//! e(k)  = y(k) − ŷ(k)                                  estimation error      (eq. 9)
//! w(k)  = A·y(k)                                       disturbance signal    (eq. 12, docs/paper.md #2)
//! ψ(k)  = [1, z⁻¹, …, z^-(nQ−1)] · (z^-d B/P) w(k)     regressor             (eq. 13)
//! ε(k)  = (S0/P) w(k) − θ(k)ᵀψ(k)                      a-priori error        (eq. 13)
//! θ(k+1)= θ(k) + F(k)ψ(k)ε(k)/(λ + ψᵀF(k)ψ)            adaptation            (eq. 15)
//! F(k+1)= (1/λ)[F − Fψψᵀ F/(λ + ψᵀFψ)]                 gain                  (eq. 17, docs/paper.md #6)
//! û(k)  = θ(k+1)ᵀφ(k) + R0·e(k) − (S0 − 1)·û(k)        road estimate         (eq. 16)
//! φ(k)  = [w(k), …, w(k−nQ+1)]
//! ```
//!
//! # How each open point of the paper is resolved (docs/paper.md), and why
//!
//! - **Virtual loop** (#1): as above. Its poles are those of P, so it is stable by
//!   construction whenever the model is stable — an unstable model is refused in
//!   [`YkObserver::new`] (the open-loop simulation ŷ would diverge).
//! - **u in eq. 12** (#2): the true road is unknown; with û in its place,
//!   w = A·e + z^-d B·û = A·y exactly, so w is computed directly from the measurement.
//! - **Eqs. 5–8** (#3): background for the internal-model argument; not computed.
//! - **nQ** (#4): the number of parameters, so deg Q = nQ − 1 (2 for one sinusoid).
//! - **Timing** (#5): ψ(k) is causal because b0 = 0; ε(k) is the a-priori error and θ(k+1),
//!   already updated with sample k, is used in û(k).
//! - **Eq. 17** (#6): printed as a scalar; the default [`GainLaw::Matrix`] is Landau's
//!   least-squares parameter adaptation with forgetting λ (RLS; the a-posteriori normalised
//!   form above). [`GainLaw::ScalarBounded`] is the printed scalar recursion
//!   f(k+1) = f(k)/(λ + f(k)ψᵀψ), used as F in eq. 15 (θ(k+1) = θ(k) + f(k+1)ψε), which keeps the
//!   step below the text's bound 2·(ψᵀψ)⁻¹ (the bound is also applied explicitly).
//! - **P** (#7): the model's poles with every complex pair's damping raised to
//!   ≥ `pole_min_damping` at the same natural frequency, times real poles at `aux_pole` up to
//!   degree nA + nB + d − 1 ([`crate::dsp::poly::design_p`]); then the minimal Bezout solution
//!   has deg S0 = nB + d − 1, deg R0 = nA − 1 ([`crate::dsp::poly::bezout`]).
//! - **Eq. 16** (#8): S0·û = θᵀφ + R0·e with φ = [w(k) … w(k−nQ+1)], as printed.
//!
//! # Scaling of the initial gain
//!
//! The regressor ψ carries the scale of B twice (w = A·y ≈ B·u, then B/P again): for a car
//! sampled at 200 Hz, B's coefficients are ~1e-4, so ψ is many orders of magnitude below the
//! road height and a fixed F(0) = 1e3·I would be a heavy regulariser (adaptation over hours).
//! F(0) is therefore `initial_gain` relative to a reference regressor power:
//! F(0) = f0 / ψ_ref² · I with ψ_ref = `reference_road_m` · max_ω |B(e^jω)|²/|P(e^jω)| (the
//! largest ψ a sinusoidal road of that amplitude can produce). With f0 = 1e3 the prior is
//! forgotten as soon as the road is more than a few percent of the reference amplitude.
//!
//! # Robustness
//!
//! - A sample whose output channel is non-finite, or beyond `divergence_limit_m` (not a
//!   physical suspension position), is a *missing observation*: y is predicted one step ahead
//!   by the ARX equation from the past outputs and past û (so w(k) = z^-d B·û(k); the
//!   free-running ŷ would drift, and w = A·y multiplies an error in y by A's large
//!   coefficients), θ and F are not adapted, the estimate carries on, the output is flagged `valid: false` and
//!   the sample is counted.
//! - ‖θ‖ is projected back onto `theta_max_norm`; the trace of F is capped at its initial
//!   value (with λ < 1 and poor excitation F would otherwise wind up).
//! - Divergence (a non-finite value anywhere, |û| or |ε| beyond `divergence_limit_m`) resets
//!   θ, F and every delay line, is counted in [`ObserverHealth::resets`], and the next sample
//!   restarts from the steady state of its own measurement. The output is never NaN.
//! - Rows that did not arrive (a step in `t_s` of more than 1.5 sample periods): up to two are
//!   missing values as above; after a longer gap the delay lines restart from the next
//!   measurement, θ kept, counted as a reset. Both count the missing samples.
//! - Start (and restart) assume the car was at rest at the first measured position: the delay
//!   lines are filled with that steady state, so a non-zero offset does not kick the
//!   adaptation. Outputs are flagged invalid for the first nP + nQ samples while the
//!   filters fill.
//!
//! `step` does not allocate: coefficients and delay lines are fixed-size arrays
//! (polynomials up to degree 16, nQ up to 32).

use serde::{Deserialize, Serialize};

use crate::drive::Measurement;
use crate::dsp::poly::{self, C64};
use crate::error::{EstimatorError, Result, check_range};
use crate::model::{ArxModel, OutputSignal};
use crate::observe::gap::{GapWatch, MAX_PREDICTED_GAP};
use crate::pipeline::{ObserverHealth, RoadObserver, RoadOutput};

/// Highest polynomial degree of A, z^-d B, S0, R0 and P.
pub const MAX_POLY_DEGREE: usize = 16;
/// Highest number of Q parameters.
pub const MAX_N_Q: usize = 32;
const NP: usize = MAX_POLY_DEGREE + 1;
const NH: usize = MAX_N_Q; // delay-line length (≥ max degree, ≥ nQ − 1)

/// Which adaptation gain of eq. (17) is used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum GainLaw {
    /// Landau's least-squares parameter adaptation with forgetting (matrix F; default).
    #[default]
    Matrix,
    /// The printed scalar eq. (17), step bounded by 2·(ψᵀψ)⁻¹.
    ScalarBounded,
}

/// Settings of the paper's observer, in physical terms.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PaperObserverSettings {
    /// Number of Q parameters nQ (deg Q = nQ − 1, docs/paper.md #4): 2 rejects one sinusoid, 12 six.
    /// 1..=32; default 12 as in the paper's Fig. 9b.
    pub n_q: usize,
    /// Forgetting factor λ of the gain (eq. 17): 1 keeps all the past (the paper's Sec. IV);
    /// below 1 tracks a changing road with a memory of ≈ 1/(1 − λ) samples. 0.9..=1; default 1.
    pub lambda: f64,
    /// f0, initial gain relative to the reference regressor power (see the module docs):
    /// F(0) = f0/ψ_ref²·I. Large = fast start, little prior. 1e-6..=1e12; default 1e3.
    pub initial_gain: f64,
    /// Road amplitude the initial gain is referred to, m; only scales F(0). Default 0.01 m.
    pub reference_road_m: f64,
    /// Gain law of eq. (17). Default [`GainLaw::Matrix`].
    pub gain_law: GainLaw,
    /// Minimum damping ratio of P's complex poles (docs/paper.md #7), 0.001..=1; default 0.8.
    pub pole_min_damping: f64,
    /// Auxiliary real pole of P, 0..=0.99; default 0.6.
    pub aux_pole: f64,
    /// Bound on ‖θ‖ (projection). 1..=1e15; default 1e9 (far above the θ of a physical car).
    pub theta_max_norm: f64,
    /// |û|, |ε| or |y| beyond this is not a road: divergence (û, ε) or a missing sample (y), m.
    /// 0.01..=1000; default 5 m.
    pub divergence_limit_m: f64,
}

impl Default for PaperObserverSettings {
    fn default() -> Self {
        PaperObserverSettings {
            n_q: 12,
            lambda: 1.0,
            initial_gain: 1e3,
            reference_road_m: 0.01,
            gain_law: GainLaw::Matrix,
            pole_min_damping: 0.8,
            aux_pole: 0.6,
            theta_max_norm: 1e9,
            divergence_limit_m: 5.0,
        }
    }
}

impl PaperObserverSettings {
    /// Checks every field, naming the first bad one.
    pub fn validate(&self) -> Result<()> {
        check_range("n_q", self.n_q as f64, 1.0, MAX_N_Q as f64, "1 ..= 32")?;
        check_range("lambda", self.lambda, 0.9, 1.0, "0.9 ..= 1")?;
        check_range(
            "initial_gain",
            self.initial_gain,
            1e-6,
            1e12,
            "1e-6 ..= 1e12",
        )?;
        check_range(
            "reference_road_m",
            self.reference_road_m,
            1e-6,
            10.0,
            "1e-6 ..= 10 m",
        )?;
        check_range(
            "pole_min_damping",
            self.pole_min_damping,
            1e-3,
            1.0,
            "0.001 ..= 1",
        )?;
        check_range("aux_pole", self.aux_pole, 0.0, 0.99, "0 ..= 0.99")?;
        check_range(
            "theta_max_norm",
            self.theta_max_norm,
            1.0,
            1e15,
            "1 ..= 1e15",
        )?;
        check_range(
            "divergence_limit_m",
            self.divergence_limit_m,
            0.01,
            1000.0,
            "0.01 ..= 1000 m",
        )?;
        Ok(())
    }
}

/// Immutable coefficients of the observer (built once from the model and the settings).
#[derive(Debug, Clone, PartialEq)]
struct Coefficients {
    a: [f64; NP],
    n_a: usize,
    /// z^-d B (bd[0] = 0).
    bd: [f64; NP],
    n_bd: usize,
    s0: [f64; NP],
    n_s: usize,
    r0: [f64; NP],
    n_r: usize,
    p: [f64; NP],
    n_p: usize,
    n_q: usize,
    lambda: f64,
    f0: f64,
    gain_law: GainLaw,
    theta_max: f64,
    limit: f64,
    dc_gain: f64,
    output: OutputSignal,
    settle: usize,
}

/// Mutable state: delay lines, θ, F, counters.
#[derive(Debug, Clone)]
struct State {
    /// Past values, index j = sample k−1−j.
    y: [f64; NH],
    y_hat: [f64; NH],
    u_hat: [f64; NH],
    w: [f64; NH],
    wf: [f64; NH],
    ws: [f64; NH],
    e: [f64; NH],
    theta: [f64; MAX_N_Q],
    f: [[f64; MAX_N_Q]; MAX_N_Q],
    f_scalar: f64,
    psi: [f64; MAX_N_Q],
    g: [f64; MAX_N_Q],
    initialised: bool,
    since_start: usize,
    health: ObserverHealth,
    /// The time stamps' gaps (samples missing before each sample).
    gaps: GapWatch,
}

/// The paper's adaptive road observer (see the module docs).
#[derive(Debug, Clone)]
pub struct YkObserver {
    c: Coefficients,
    s: State,
}

fn to_array(p: &[f64], name: &'static str) -> Result<([f64; NP], usize)> {
    if p.len() > NP {
        return Err(EstimatorError::OutOfRange {
            name,
            value: (p.len() - 1) as f64,
            expected: "polynomial degree <= 16",
        });
    }
    let mut out = [0.0; NP];
    out[..p.len()].copy_from_slice(p);
    Ok((out, p.len().saturating_sub(1)))
}

#[inline]
fn push(buf: &mut [f64; NH], len: usize, x: f64) {
    if len == 0 {
        return;
    }
    buf.copy_within(0..len - 1, 1);
    buf[0] = x;
}

impl YkObserver {
    /// Builds the observer for `model`: designs P, solves the Bezout equation (3) for S0, R0.
    ///
    /// Errors: invalid settings or model ([`EstimatorError::OutOfRange`]), an unstable model
    /// ([`EstimatorError::UnstableModel`]), A and z^-d B not coprime
    /// ([`EstimatorError::Numerical`]).
    pub fn new(model: &ArxModel, settings: &PaperObserverSettings) -> Result<YkObserver> {
        settings.validate()?;
        check_range(
            "model.sample_rate_hz",
            model.sample_rate_hz,
            1e-3,
            1e9,
            "> 0 Hz",
        )?;
        if model.a.first() != Some(&1.0) {
            return Err(EstimatorError::OutOfRange {
                name: "model.a[0]",
                value: model.a.first().copied().unwrap_or(f64::NAN),
                expected: "a[0] = 1 (monic A)",
            });
        }
        if model.b.first() != Some(&0.0) || model.b.len() < 2 {
            return Err(EstimatorError::OutOfRange {
                name: "model.b[0]",
                value: model.b.first().copied().unwrap_or(f64::NAN),
                expected: "b[0] = 0 and nB >= 1 (strictly proper model, eq. 2)",
            });
        }
        if model.a.iter().chain(&model.b).any(|x| !x.is_finite()) {
            return Err(EstimatorError::OutOfRange {
                name: "model",
                value: f64::NAN,
                expected: "finite coefficients",
            });
        }
        let (n_a, n_b, d) = (model.n_a(), model.n_b(), model.d);
        let deg_p = n_a + n_b + d - 1;
        if n_a == 0 || deg_p > MAX_POLY_DEGREE {
            return Err(EstimatorError::OutOfRange {
                name: "model order nA + nB + d - 1",
                value: deg_p as f64,
                expected: "1 <= nA and nA + nB + d - 1 <= 16",
            });
        }
        let rho = poly::max_root_modulus(&model.a)?;
        if rho >= 1.0 {
            return Err(EstimatorError::UnstableModel {
                max_pole_modulus: rho,
                detail: "the observer simulates the model open loop (eq. 9); identify a stable \
                         model (lower orders, richer excitation) or use arx_from_quarter_car"
                    .into(),
            });
        }
        let p = poly::design_p(
            &model.a,
            n_b,
            d,
            settings.pole_min_damping,
            settings.aux_pole,
        )?;
        let (s0, r0) = poly::bezout(&model.a, &model.b, d, &p)?;
        let bd = poly::delay(&model.b, d);
        // ψ_ref = road_ref · max_ω |Bd|²/|P| on a fine grid.
        let peak = (0..=2000)
            .map(|i| {
                let z = C64::from_polar(1.0, std::f64::consts::PI * i as f64 / 2000.0);
                let bz = poly::eval(&bd, z).norm();
                bz * bz / poly::eval(&p, z).norm().max(1e-300)
            })
            .fold(0.0, f64::max);
        let psi_ref = settings.reference_road_m * peak;
        if !(psi_ref.is_finite() && psi_ref > 0.0) {
            return Err(EstimatorError::Numerical(
                "observer: the regressor filter B²/P has no gain".into(),
            ));
        }
        let f0 = settings.initial_gain / (psi_ref * psi_ref);
        if !f0.is_finite() {
            return Err(EstimatorError::Numerical(
                "observer: initial gain overflows (B is too small)".into(),
            ));
        }
        let (a_arr, n_a) = to_array(&model.a, "model.a")?;
        let (bd_arr, n_bd) = to_array(&bd, "z^-d B")?;
        let (s0_arr, n_s) = to_array(&s0, "S0")?;
        let (r0_arr, n_r1) = to_array(&r0, "R0")?;
        let (p_arr, n_p) = to_array(&p, "P")?;
        let dc = model.dc_gain();
        let c = Coefficients {
            a: a_arr,
            n_a,
            bd: bd_arr,
            n_bd,
            s0: s0_arr,
            n_s,
            r0: r0_arr,
            n_r: n_r1,
            p: p_arr,
            n_p,
            n_q: settings.n_q,
            lambda: settings.lambda,
            f0,
            gain_law: settings.gain_law,
            theta_max: settings.theta_max_norm,
            limit: settings.divergence_limit_m,
            dc_gain: if dc.is_finite() && dc.abs() > 1e-9 {
                dc
            } else {
                0.0
            },
            output: model.output,
            settle: n_p + settings.n_q,
        };
        let s = State {
            y: [0.0; NH],
            y_hat: [0.0; NH],
            u_hat: [0.0; NH],
            w: [0.0; NH],
            wf: [0.0; NH],
            ws: [0.0; NH],
            e: [0.0; NH],
            theta: [0.0; MAX_N_Q],
            f: [[0.0; MAX_N_Q]; MAX_N_Q],
            f_scalar: f0,
            psi: [0.0; MAX_N_Q],
            g: [0.0; MAX_N_Q],
            initialised: false,
            since_start: 0,
            health: ObserverHealth::default(),
            gaps: GapWatch::new(model.sample_rate_hz),
        };
        let mut obs = YkObserver { c, s };
        obs.reset_adaptation();
        Ok(obs)
    }

    /// The closed-loop polynomial P of eq. (3).
    pub fn p(&self) -> &[f64] {
        &self.c.p[..=self.c.n_p]
    }
    /// The central controller's S0 (monic).
    pub fn s0(&self) -> &[f64] {
        &self.c.s0[..=self.c.n_s]
    }
    /// The central controller's R0.
    pub fn r0(&self) -> &[f64] {
        &self.c.r0[..=self.c.n_r]
    }
    /// The initial gain F(0) = f0/ψ_ref² actually used (per diagonal element).
    pub fn initial_gain_absolute(&self) -> f64 {
        self.c.f0
    }
    /// θ (the coefficients of Q̂, θ0 first).
    pub fn theta(&self) -> &[f64] {
        &self.s.theta[..self.c.n_q]
    }

    /// Forgets everything (θ, F, delay lines); counters are kept.
    pub fn reset(&mut self) {
        self.reset_adaptation();
        self.s.initialised = false;
    }

    fn reset_adaptation(&mut self) {
        let n = self.c.n_q;
        self.s.theta = [0.0; MAX_N_Q];
        for (i, row) in self.s.f.iter_mut().enumerate() {
            *row = [0.0; MAX_N_Q];
            if i < n {
                row[i] = self.c.f0;
            }
        }
        self.s.f_scalar = self.c.f0;
    }

    /// Fills every delay line with the steady state of a car resting at output `y0`.
    fn initialise(&mut self, y0: f64) {
        let c = &self.c;
        let s = &mut self.s;
        let a1: f64 = c.a[..=c.n_a].iter().sum();
        let w0 = a1 * y0;
        let p1: f64 = c.p[..=c.n_p].iter().sum();
        let b1: f64 = c.bd[..=c.n_bd].iter().sum();
        let s1: f64 = c.s0[..=c.n_s].iter().sum();
        let (wf0, ws0) = if p1.abs() > 1e-300 {
            (b1 / p1 * w0, s1 / p1 * w0)
        } else {
            (0.0, 0.0)
        };
        let u0 = if c.dc_gain != 0.0 {
            y0 / c.dc_gain
        } else {
            0.0
        };
        s.y = [y0; NH];
        s.y_hat = [y0; NH];
        s.u_hat = [u0; NH];
        s.w = [w0; NH];
        s.wf = [wf0; NH];
        s.ws = [ws0; NH];
        s.e = [0.0; NH];
        s.initialised = true;
        s.since_start = 0;
    }

    /// One sample of the observer on the output value `y` (NaN = missing). Allocation-free.
    pub fn step_output(&mut self, y: f64) -> RoadOutput {
        let missing = !(y.is_finite() && y.abs() <= self.c.limit);
        if missing {
            self.s.health.missing_samples += 1;
        }
        if !self.s.initialised {
            if missing {
                return RoadOutput {
                    z_r_hat_m: 0.0,
                    valid: false,
                };
            }
            self.initialise(y);
        }
        let c = &self.c;
        let s = &mut self.s;
        let nq = c.n_q;

        // ŷ(k) = z^-d B/A û (eq. 9): b0 = 0, so only past û enter.
        let mut y_hat = 0.0;
        for i in 1..=c.n_a {
            y_hat -= c.a[i] * s.y_hat[i - 1];
        }
        for j in 1..=c.n_bd {
            y_hat += c.bd[j] * s.u_hat[j - 1];
        }
        // A missing y is predicted one step ahead by the ARX equation from past outputs and
        // past û, i.e. w(k) = z^-d B·û(k). (The free-running ŷ drifts, and w = A·y multiplies
        // any error in y by A's large coefficients.)
        let y_k = if missing {
            let mut pred = 0.0;
            for i in 1..=c.n_a {
                pred -= c.a[i] * s.y[i - 1];
            }
            for j in 1..=c.n_bd {
                pred += c.bd[j] * s.u_hat[j - 1];
            }
            pred
        } else {
            y
        };
        let e = y_k - y_hat;
        // w(k) = A·y(k) (eq. 12 with û, docs/paper.md #2).
        let mut w = y_k;
        for i in 1..=c.n_a {
            w += c.a[i] * s.y[i - 1];
        }
        // (z^-d B/P) w and (S0/P) w (eq. 13).
        let mut wf = 0.0;
        let mut ws = w;
        for i in 1..=c.n_p {
            wf -= c.p[i] * s.wf[i - 1];
            ws -= c.p[i] * s.ws[i - 1];
        }
        for j in 1..=c.n_bd {
            wf += c.bd[j] * s.w[j - 1];
        }
        for j in 1..=c.n_s {
            ws += c.s0[j] * s.w[j - 1];
        }
        // ψ(k) = [wf(k), …, wf(k−nQ+1)]; ε(k) a priori (docs/paper.md #5).
        s.psi[0] = wf;
        s.psi[1..nq].copy_from_slice(&s.wf[..nq - 1]);
        let mut eps = ws;
        for i in 0..nq {
            eps -= s.theta[i] * s.psi[i];
        }
        if !missing {
            adapt(c, s, eps);
        }
        // û(k) = θ(k+1)ᵀφ(k) + R0·e(k) − (S0 − 1)·û(k) (eq. 16), φ = [w(k) … w(k−nQ+1)].
        let mut u_hat = s.theta[0] * w;
        for i in 1..nq {
            u_hat += s.theta[i] * s.w[i - 1];
        }
        u_hat += c.r0[0] * e;
        for j in 1..=c.n_r {
            u_hat += c.r0[j] * s.e[j - 1];
        }
        for i in 1..=c.n_s {
            u_hat -= c.s0[i] * s.u_hat[i - 1];
        }

        let theta_ok = s.theta[..nq].iter().all(|t| t.is_finite());
        let diverged = !(u_hat.is_finite()
            && eps.is_finite()
            && theta_ok
            && u_hat.abs() <= c.limit
            && eps.abs() <= c.limit);
        if diverged {
            s.health.resets += 1;
            self.reset();
            return RoadOutput {
                z_r_hat_m: 0.0,
                valid: false,
            };
        }

        let hist = NH;
        push(&mut s.y, c.n_a.max(1), y_k);
        push(&mut s.y_hat, c.n_a.max(1), y_hat);
        push(&mut s.u_hat, c.n_bd.max(c.n_s).max(1), u_hat);
        push(&mut s.w, c.n_bd.max(c.n_s).max(nq).min(hist), w);
        push(&mut s.wf, c.n_p.max(nq).min(hist), wf);
        push(&mut s.ws, c.n_p.max(1), ws);
        push(&mut s.e, c.n_r.max(1), e);
        s.since_start = s.since_start.saturating_add(1);
        RoadOutput {
            z_r_hat_m: u_hat,
            valid: !missing && s.since_start > c.settle,
        }
    }
}

/// Eqs. (15) and (17): one adaptation step with the a-priori error `eps`.
#[inline]
fn adapt(c: &Coefficients, s: &mut State, eps: f64) {
    let n = c.n_q;
    let lambda = c.lambda;
    match c.gain_law {
        GainLaw::Matrix => {
            // g = Fψ, den = λ + ψᵀFψ.
            let mut den = lambda;
            for i in 0..n {
                let mut gi = 0.0;
                for j in 0..n {
                    gi += s.f[i][j] * s.psi[j];
                }
                s.g[i] = gi;
                den += s.psi[i] * gi;
            }
            if !(den.is_finite() && den > 0.0) {
                return;
            }
            let k = eps / den;
            for i in 0..n {
                s.theta[i] += s.g[i] * k;
            }
            // F ← (F − g gᵀ/den)/λ.
            // Upper triangle, mirrored: F stays exactly symmetric.
            let inv_den = 1.0 / den;
            let inv_l = 1.0 / lambda;
            let mut trace = 0.0;
            for i in 0..n {
                let gi = s.g[i] * inv_den;
                for j in i..n {
                    let v = (s.f[i][j] - gi * s.g[j]) * inv_l;
                    s.f[i][j] = v;
                    s.f[j][i] = v;
                }
                trace += s.f[i][i];
            }
            // Anti-windup: trace(F) ≤ trace(F(0)).
            let trace_max = c.f0 * n as f64;
            if trace > trace_max {
                let k = trace_max / trace;
                for row in s.f[..n].iter_mut() {
                    for v in row[..n].iter_mut() {
                        *v *= k;
                    }
                }
            } else if trace.is_nan() || trace <= 0.0 {
                // Lost positive definiteness to rounding: restart the gain, keep θ.
                for (i, row) in s.f[..n].iter_mut().enumerate() {
                    for (j, v) in row[..n].iter_mut().enumerate() {
                        *v = if i == j { c.f0 } else { 0.0 };
                    }
                }
            }
        }
        GainLaw::ScalarBounded => {
            let pp: f64 = s.psi[..n].iter().map(|x| x * x).sum();
            // f(k+1) = f(k)/(λ + f(k)ψᵀψ) (eq. 17), used as the step of eq. (15).
            let mut g = s.f_scalar / (lambda + s.f_scalar * pp);
            if pp > 0.0 {
                g = g.min(2.0 / pp);
            }
            if !g.is_finite() {
                return;
            }
            for i in 0..n {
                s.theta[i] += g * s.psi[i] * eps;
            }
            s.f_scalar = g.min(c.f0);
        }
    }
    let norm = s.theta[..n].iter().map(|t| t * t).sum::<f64>().sqrt();
    if norm > c.theta_max {
        let k = c.theta_max / norm;
        for t in s.theta[..n].iter_mut() {
            *t *= k;
        }
    }
}

impl RoadObserver for YkObserver {
    fn step(&mut self, m: &Measurement) -> Option<RoadOutput> {
        let missing = self.s.gaps.missing_before(m.t_s);
        if missing > 0 && missing <= MAX_PREDICTED_GAP && self.s.initialised {
            // Rows that did not arrive are missing values: each predicted one step ahead by the
            // ARX equation, as a missing value is (and counted there); their outputs belong to
            // no input.
            for _ in 0..missing {
                let _ = self.step_output(f64::NAN);
            }
        } else if missing > 0 {
            self.s.health.missing_samples += missing;
            if self.s.initialised {
                // The delay lines start afresh at the next output; θ, the road's model, stays.
                self.s.health.resets += 1;
                self.s.initialised = false;
            }
        }
        Some(self.step_output(self.c.output.of(m)))
    }

    fn health(&self) -> ObserverHealth {
        self.s.health
    }

    fn parameters(&self) -> &[f64] {
        self.theta()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::identify::arx::{arx_from_quarter_car, paper_fig4_model, simulate_arx};
    use crate::vehicle::VehicleConfig;

    const FS: f64 = 200.0;

    fn car_model(name: &str) -> ArxModel {
        let car = VehicleConfig::preset(name).unwrap().quarter_car;
        arx_from_quarter_car(&car, car.c_nominal_ns_per_m, FS, OutputSignal::default()).unwrap()
    }

    fn sine(f: f64, amp: f64, n: usize) -> Vec<f64> {
        (0..n)
            .map(|k| amp * (std::f64::consts::TAU * f * k as f64 / FS).sin())
            .collect()
    }

    fn nrmse(est: &[f64], truth: &[f64]) -> f64 {
        let num: f64 = est.iter().zip(truth).map(|(a, b)| (a - b) * (a - b)).sum();
        let den: f64 = truth.iter().map(|b| b * b).sum();
        (num / den).sqrt()
    }

    /// Runs the observer on y; returns the road estimates and θ after every sample.
    fn run(obs: &mut YkObserver, y: &[f64]) -> (Vec<f64>, Vec<Vec<f64>>) {
        let mut est = Vec::with_capacity(y.len());
        let mut thetas = Vec::with_capacity(y.len());
        for &v in y {
            let out = obs.step_output(v);
            assert!(out.z_r_hat_m.is_finite());
            est.push(out.z_r_hat_m);
            thetas.push(obs.theta().to_vec());
        }
        (est, thetas)
    }

    fn norm(v: &[f64]) -> f64 {
        v.iter().map(|x| x * x).sum::<f64>().sqrt()
    }

    #[test]
    fn bezout_identity_and_p_design_hold_in_the_observer() {
        for name in ["sedan", "inove"] {
            let m = car_model(name);
            let obs = YkObserver::new(&m, &PaperObserverSettings::default()).unwrap();
            let lhs = poly::add(&poly::mul(&m.a, obs.s0()), &poly::mul(&m.b, obs.r0()));
            let p = obs.p();
            assert_eq!(p.len(), 4 + 4 - 1 + 1);
            assert_eq!(obs.s0().len(), 4);
            assert_eq!(obs.r0().len(), 4);
            let scale: f64 = p.iter().map(|x| x.abs()).sum();
            for i in 0..lhs.len().max(p.len()) {
                let l = lhs.get(i).copied().unwrap_or(0.0);
                let r = p.get(i).copied().unwrap_or(0.0);
                assert!((l - r).abs() < 1e-10 * scale, "{name} z^-{i}: {l} vs {r}");
            }
            for r in poly::roots(p).unwrap() {
                assert!(r.norm() < 1.0);
                if r.im.abs() > 1e-9 {
                    let st = r.ln();
                    assert!(-st.re / st.norm() >= 0.8 - 1e-9, "{name}: {r}");
                }
            }
        }
    }

    /// The paper's sine test (Fig. 6): 7 Hz, 10 cm road, nQ = 2.
    #[test]
    fn sine_road_nq2_converges_and_tracks() {
        for name in ["sedan", "inove"] {
            let m = car_model(name);
            let settings = PaperObserverSettings {
                n_q: 2,
                ..PaperObserverSettings::default()
            };
            let mut obs = YkObserver::new(&m, &settings).unwrap();
            let u = sine(7.0, 0.1, 2000);
            let y = simulate_arx(&m, &u);
            let (est, thetas) = run(&mut obs, &y);
            let last = thetas.last().unwrap().clone();
            let settled = thetas
                .iter()
                .rposition(|t| {
                    let d: Vec<f64> = t.iter().zip(&last).map(|(a, b)| a - b).collect();
                    norm(&d) > 0.05 * norm(&last)
                })
                .map_or(0, |k| k + 1);
            assert!(
                (settled as f64) / FS < 3.0,
                "{name}: θ settles at {} s",
                settled as f64 / FS
            );
            let e = nrmse(&est[600..], &u[600..]);
            assert!(e < 0.05, "{name}: NRMSE {e}");
            assert_eq!(obs.health(), ObserverHealth::default());
            // The paper's frequency read-out f = fs·arccos(−θ1/2)/(2π) only holds for its own
            // normalisation of Q; here θ is finite and non-trivial.
            assert!(norm(&last) > 1.0);
        }
    }

    #[test]
    fn sine_road_nq12_and_scalar_gain_also_track() {
        let m = car_model("inove");
        let u = sine(7.0, 0.1, 2000);
        let y = simulate_arx(&m, &u);
        let mut obs = YkObserver::new(&m, &PaperObserverSettings::default()).unwrap();
        let (est, _) = run(&mut obs, &y);
        let e = nrmse(&est[600..], &u[600..]);
        assert!(e < 0.01, "nQ = 12: NRMSE {e}");
        let scalar = PaperObserverSettings {
            n_q: 2,
            gain_law: GainLaw::ScalarBounded,
            ..PaperObserverSettings::default()
        };
        let mut obs = YkObserver::new(&m, &scalar).unwrap();
        let (est, _) = run(&mut obs, &y);
        let e = nrmse(&est[600..], &u[600..]);
        assert!(e < 0.1, "scalar gain: NRMSE {e}");
    }

    #[test]
    fn gain_matrix_stays_symmetric_positive() {
        let m = car_model("sedan");
        let settings = PaperObserverSettings {
            lambda: 0.98,
            ..PaperObserverSettings::default()
        };
        let mut obs = YkObserver::new(&m, &settings).unwrap();
        let u: Vec<f64> = sine(3.0, 0.05, 3000)
            .iter()
            .zip(sine(11.0, 0.02, 3000))
            .map(|(a, b)| a + b)
            .collect();
        let y = simulate_arx(&m, &u);
        let n = settings.n_q;
        for (k, &v) in y.iter().enumerate() {
            obs.step_output(v);
            if k % 100 == 0 {
                let f = &obs.s.f;
                let mut trace = 0.0;
                for (i, row) in f[..n].iter().enumerate() {
                    assert!(row[i] > 0.0, "k {k}: F[{i}][{i}] = {}", row[i]);
                    trace += row[i];
                    for (j, v) in row[..n].iter().enumerate() {
                        assert_eq!(*v, f[j][i]);
                    }
                }
                assert!(trace <= obs.c.f0 * n as f64 * (1.0 + 1e-12));
            }
        }
    }

    #[test]
    fn missing_rows_are_predicted_through_when_few_and_restart_the_delay_lines_when_many() {
        let m = car_model("sedan");
        let settings = PaperObserverSettings {
            n_q: 2,
            ..PaperObserverSettings::default()
        };
        let u = sine(7.0, 0.1, 4000);
        let y = simulate_arx(&m, &u);
        // Rows cut out: one at 1000, two at 2000, twelve from 3000 on.
        let cut = |k: usize| k == 1000 || (2000..2002).contains(&k) || (3000..3012).contains(&k);
        let run = |cut: &dyn Fn(usize) -> bool| {
            let mut obs = YkObserver::new(&m, &settings).unwrap();
            let mut out = Vec::new();
            for (k, &v) in y.iter().enumerate().filter(|(k, _)| !cut(*k)) {
                let meas = Measurement {
                    t_s: k as f64 / FS,
                    z_def_m: v,
                    ..Measurement::default()
                };
                out.push((k, obs.step(&meas).unwrap()));
            }
            (obs, out)
        };
        let (obs, out) = run(&cut);
        let h = obs.health();
        assert_eq!(h.missing_samples, 1 + 2 + 12);
        assert_eq!(h.resets, 1, "{h:?}");
        assert_eq!(out.len(), y.len() - 15);
        assert!(out.iter().all(|(_, o)| o.z_r_hat_m.is_finite()));
        // The restart after the long gap is flagged while its filters fill, and θ was kept:
        // the estimate is back on the road within a few periods of the sine.
        let after: Vec<_> = out.iter().filter(|(k, _)| *k >= 3012).collect();
        assert!(!after[0].1.valid);
        let (est, road): (Vec<f64>, Vec<f64>) = after[60..]
            .iter()
            .map(|(k, o)| (o.z_r_hat_m, u[*k]))
            .unzip();
        let e = nrmse(&est, &road);
        assert!(e < 0.05, "NRMSE after the restart {e}");
        // Predicted through, a short gap leaves the estimate as close to the road as none.
        let (_, whole) = run(&|_| false);
        let err = |out: &[(usize, RoadOutput)], from: usize, to: usize| {
            out.iter()
                .filter(|(k, _)| (from..to).contains(k))
                .map(|(k, o)| (o.z_r_hat_m - u[*k]).abs())
                .fold(0.0, f64::max)
        };
        let (gap, none) = (err(&out, 2002, 2200), err(&whole, 2002, 2200));
        assert!(
            gap <= 1.5 * none + 1e-3,
            "after two missing rows {gap} against {none}"
        );
    }

    #[test]
    fn missing_samples_are_skipped_counted_and_flagged() {
        let m = car_model("sedan");
        let settings = PaperObserverSettings {
            n_q: 2,
            ..PaperObserverSettings::default()
        };
        let u = sine(7.0, 0.1, 2000);
        let mut y = simulate_arx(&m, &u);
        let mut expected = 0;
        for k in (700..1900).step_by(97) {
            y[k] = if k % 2 == 0 { f64::NAN } else { 1e6 };
            expected += 1;
        }
        let mut obs = YkObserver::new(&m, &settings).unwrap();
        let mut est = Vec::new();
        for (k, &v) in y.iter().enumerate() {
            let out = obs.step_output(v);
            assert!(out.z_r_hat_m.is_finite());
            if !v.is_finite() || v.abs() > 1.0 {
                assert!(!out.valid, "sample {k} should be flagged");
            }
            est.push(out.z_r_hat_m);
        }
        let h = obs.health();
        assert_eq!(h.missing_samples, expected);
        assert_eq!(h.resets, 0);
        let e = nrmse(&est[600..], &u[600..]);
        assert!(e < 0.05, "NRMSE with gaps {e}");
        // Through the trait: a NaN channel of the measurement is missing too.
        let meas = Measurement {
            z_def_m: f64::NAN,
            ..Measurement::default()
        };
        let out = obs.step(&meas).unwrap();
        assert!(!out.valid && out.z_r_hat_m.is_finite());
        assert_eq!(obs.health().missing_samples, expected + 1);
        assert_eq!(obs.lag_samples(), 0);
        assert_eq!(obs.parameters().len(), 2);
    }

    #[test]
    fn divergence_is_reset_counted_and_recovered() {
        let m = car_model("sedan");
        let settings = PaperObserverSettings {
            n_q: 2,
            ..PaperObserverSettings::default()
        };
        let u = sine(7.0, 0.1, 3000);
        let mut y = simulate_arx(&m, &u);
        // A glitch below the plausibility limit but far beyond the model: û explodes.
        y[1000] += 0.5;
        let mut obs = YkObserver::new(&m, &settings).unwrap();
        let mut est = Vec::new();
        let mut invalid_after_reset = false;
        for (k, &v) in y.iter().enumerate() {
            let out = obs.step_output(v);
            assert!(out.z_r_hat_m.is_finite());
            if (1000..1010).contains(&k) && !out.valid {
                invalid_after_reset = true;
            }
            est.push(out.z_r_hat_m);
        }
        assert!(obs.health().resets >= 1, "{:?}", obs.health());
        assert!(invalid_after_reset);
        let e = nrmse(&est[2000..], &u[2000..]);
        assert!(e < 0.05, "NRMSE after recovery {e}");
        assert!(obs.theta().iter().all(|t| t.is_finite()));
    }

    #[test]
    fn same_input_gives_identical_output() {
        let m = car_model("sedan");
        let u = sine(5.0, 0.05, 800);
        let y = simulate_arx(&m, &u);
        let mut a = YkObserver::new(&m, &PaperObserverSettings::default()).unwrap();
        let mut b = a.clone();
        for &v in &y {
            let (oa, ob) = (a.step_output(v), b.step_output(v));
            assert_eq!(oa.z_r_hat_m.to_bits(), ob.z_r_hat_m.to_bits());
        }
    }

    #[test]
    fn bad_settings_and_models_are_refused_by_name() {
        let m = car_model("sedan");
        for (s, name) in [
            (
                PaperObserverSettings {
                    n_q: 0,
                    ..Default::default()
                },
                "n_q",
            ),
            (
                PaperObserverSettings {
                    n_q: 33,
                    ..Default::default()
                },
                "n_q",
            ),
            (
                PaperObserverSettings {
                    lambda: 0.5,
                    ..Default::default()
                },
                "lambda",
            ),
            (
                PaperObserverSettings {
                    initial_gain: f64::NAN,
                    ..Default::default()
                },
                "initial_gain",
            ),
            (
                PaperObserverSettings {
                    aux_pole: 1.0,
                    ..Default::default()
                },
                "aux_pole",
            ),
            (
                PaperObserverSettings {
                    divergence_limit_m: 0.0,
                    ..Default::default()
                },
                "divergence_limit_m",
            ),
        ] {
            match YkObserver::new(&m, &s) {
                Err(EstimatorError::OutOfRange { name: got, .. }) => assert_eq!(got, name),
                other => panic!("{name}: {other:?}"),
            }
        }
        assert!(matches!(
            YkObserver::new(&paper_fig4_model(), &PaperObserverSettings::default()),
            Err(EstimatorError::UnstableModel { .. })
        ));
        // B sharing a root of A: no Bezout solution.
        let a = poly::from_roots(&[C64::new(0.5, 0.0), C64::new(0.8, 0.0)]);
        let common = ArxModel {
            a,
            b: poly::mul(&[0.0, 1.0], &[1.0, -0.5]),
            d: 0,
            sample_rate_hz: FS,
            output: OutputSignal::default(),
            fit_percent: None,
        };
        assert!(matches!(
            YkObserver::new(&common, &PaperObserverSettings::default()),
            Err(EstimatorError::Numerical(_))
        ));
        let improper = ArxModel {
            b: vec![0.1, 0.2],
            ..m.clone()
        };
        assert!(YkObserver::new(&improper, &PaperObserverSettings::default()).is_err());
    }
}

/// The observer on a car identified from a noisy simulated calibration drive, tracking the
/// simulator's clean sine road (both drives made in the test).
#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod simulated_drive_tests {
    use super::*;
    use crate::identify::arx::simulated_drive_tests::drive;
    use crate::identify::arx::{ArxSettings, identify_arx};
    use crate::vehicle::SensorNoise;

    #[test]
    fn identified_sedan_tracks_the_simulators_sine_road() {
        let (cu, cy) = drive("calibration", 5, SensorNoise::REALISTIC);
        let (u, y) = drive("sine", 6, SensorNoise::NONE);
        let model = identify_arx(&cu, &cy, 200.0, &ArxSettings::default())
            .unwrap()
            .model;
        let settings = PaperObserverSettings {
            n_q: 2,
            ..PaperObserverSettings::default()
        };
        let mut obs = YkObserver::new(&model, &settings).unwrap();
        let est: Vec<f64> = y.iter().map(|&v| obs.step_output(v).z_r_hat_m).collect();
        let num: f64 = (600..u.len()).map(|k| (est[k] - u[k]).powi(2)).sum();
        let den: f64 = (600..u.len()).map(|k| u[k].powi(2)).sum();
        let e = (num / den).sqrt();
        assert!(e < 0.05, "NRMSE {e}");
    }
}
