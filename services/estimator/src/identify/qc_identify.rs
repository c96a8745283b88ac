//! Quarter-car identification from one calibration drive with the true road (`roadprof
//! identify`): the physical parameters the Kalman observer needs and the sensor noise levels.
//!
//! # Parameters
//! The two equations of motion are static linear relations between signals at the same instant,
//! so they survive any linear time-invariant pre-filter applied to every signal alike. Each is
//! fitted by least squares after a band-pass (0.2–30 Hz, 2nd-order Butterworth each side) that
//! removes offsets and most of the white sensor noise, with the noisiest signal on the
//! left-hand side so that its noise only adds scatter, not bias (errors in variables):
//!
//! ```text
//! z̈_s            = θ1 z_def + θ2 F                  θ2 = −1/m_s,  θ1 = −k_s/m_s
//! z_us − z_r      = ψ1 z_def + ψ2 F + ψ3 z̈_us         ψ2 = 1/k_t,   ψ1 = k_s/k_t, ψ3 = −m_us/k_t
//! ż_def           = F / c                             (c: the drive's mean damping)
//! ```
//!
//! The first gives m_s and k_s, the second k_t and m_us (and a second k_s, reported as a check).
//! The tyre deflection needs the unsprung position z_us; where that channel is missing it is
//! taken as z_s − z_def.
//!
//! # Noise levels
//! - positions: the three position channels are measured independently, so
//!   z_s − z_us − z_def is pure noise with variance 3σ_p² (exact, model-free); without absolute
//!   positions the second difference of z_def against dt²(z̈_s − z̈_us) is used (variance 6σ_p²).
//! - force: the white floor of the channel above 0.6 × Nyquist (a 4th-order
//!   Butterworth high-pass whose white-noise gain is computed exactly) for the force, where the
//!   damper's response to the road has died out. The accelerometers from the same band of the
//!   sprung equation's raw residual, whose variance there is σ_a² + (k_s σ_p/m_s)² + (σ_F/m_s)²
//!   (the unsprung accelerometer's floor is masked by the tyre's direct response to the road).
//!   Both floors are taken robustly, from the median absolute value (1.4826 × median |x| for
//!   a normal noise): a semi-active damper switching its level steps the force, and each step
//!   puts a burst of real signal into the band that the root mean square read as noise (on
//!   drives with switched damping it read the force's noise 5–10 × too high, and a small car's
//!   accelerometers 100 × through the residual's misfit at the body and wheel modes).

use nalgebra::{DMatrix, DVector};

use crate::drive::DriveSample;
use crate::dsp::filters::Biquad;
use crate::error::{EstimatorError, Result, check_range};
use crate::vehicle::{QuarterCarParams, SensorNoise};

/// Fit quality of one regression.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EquationFit {
    /// Coefficient of determination of the pre-filtered fit, 0..1.
    pub r_squared: f64,
    /// RMS of the pre-filtered residual, in the left-hand side's unit.
    pub residual_rms: f64,
}

/// Result of [`identify_quarter_car`].
#[derive(Debug, Clone, PartialEq)]
pub struct QuarterCarIdentification {
    /// Identified parameters (`c_nominal_ns_per_m` = the drive's mean damping; no levels).
    pub params: QuarterCarParams,
    /// Identified sensor noise (standard deviation per sample).
    pub noise: SensorNoise,
    /// Sprung equation z̈_s = θ1 z_def + θ2 F (residual in m/s²).
    pub sprung_fit: EquationFit,
    /// Tyre equation z_us − z_r = ψ1 z_def + ψ2 F + ψ3 z̈_us (residual in m).
    pub tyre_fit: EquationFit,
    /// Damper ż_def = F/c (residual in m/s).
    pub damper_fit: EquationFit,
    /// k_s from the tyre equation, N/m (a check of the sprung equation's k_s).
    pub k_s_from_tyre_n_per_m: f64,
    /// RMS of the raw (unfiltered) sprung-equation residual, m/s².
    pub sprung_residual_raw_rms_mps2: f64,
    /// White floor of z̈_s above 0.6 × Nyquist, m/s² (≥ the accelerometer noise: a check).
    pub acc_noise_floor_mps2: f64,
    /// Samples used.
    pub samples_used: usize,
}

/// Impulse response energy of a cascade (white-noise variance gain).
pub(crate) fn noise_gain(sections: &[Biquad]) -> f64 {
    let mut x = vec![0.0; 20_000];
    x[0] = 1.0;
    for s in sections {
        x = s.filter_slice(&x);
    }
    x.iter().map(|v| v * v).sum()
}

/// Standard deviation of a zero-mean normal noise from the median of |x| (1.4826 × median):
/// unmoved by sparse bursts of signal. 0 for no samples.
fn robust_sd(x: &[f64]) -> f64 {
    let mut a: Vec<f64> = x
        .iter()
        .map(|v| v.abs())
        .filter(|v| v.is_finite())
        .collect();
    if a.is_empty() {
        return 0.0;
    }
    let mid = a.len() / 2;
    let (_, median, _) = a.select_nth_unstable_by(mid, f64::total_cmp);
    1.482_602_218_505_602 * *median
}

pub(crate) fn cascade(sections: &[Biquad], x: &[f64]) -> Vec<f64> {
    let mut y = x.to_vec();
    for s in sections {
        y = s.filter_slice(&y);
    }
    y
}

/// Least squares y ≈ X θ on rows from `skip` on; returns θ and the fit.
///
/// The normal equations are summed straight from the columns: the self-calibration's lag
/// search runs this on every pair of lags of every refit block, and building X (and Xᵀ) as
/// matrices cost more than the fit.
pub(crate) fn regress(cols: &[&[f64]], y: &[f64], skip: usize) -> Result<(Vec<f64>, EquationFit)> {
    let n = y.len().saturating_sub(skip);
    let p = cols.len();
    if n < 10 * p {
        return Err(EstimatorError::NotEnoughData(format!(
            "{n} samples for a {p}-parameter regression"
        )));
    }
    let y = &y[skip..];
    let x: Vec<&[f64]> = cols.iter().map(|c| &c[skip..skip + n]).collect();
    let mut xtx = DMatrix::zeros(p, p);
    let mut xty = DVector::zeros(p);
    for a in 0..p {
        xty[a] = dot(x[a], y);
        for b in a..p {
            let s = dot(x[a], x[b]);
            xtx[(a, b)] = s;
            xtx[(b, a)] = s;
        }
    }
    let theta = xtx
        .lu()
        .solve(&xty)
        .ok_or_else(|| EstimatorError::Numerical("singular regression (no excitation?)".into()))?;
    let ss_res: f64 = (0..n)
        .map(|i| {
            let fitted: f64 = x.iter().zip(theta.iter()).map(|(c, t)| c[i] * t).sum();
            (y[i] - fitted).powi(2)
        })
        .sum();
    let mean = y.iter().sum::<f64>() / n as f64;
    let ss_tot: f64 = y.iter().map(|v| (v - mean).powi(2)).sum();
    let fit = EquationFit {
        r_squared: if ss_tot > 0.0 {
            1.0 - ss_res / ss_tot
        } else {
            0.0
        },
        residual_rms: (ss_res / n as f64).sqrt(),
    };
    Ok((theta.iter().copied().collect(), fit))
}

/// Σ a_i b_i over the shorter of the two.
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(u, v)| u * v).sum()
}

pub(crate) fn rms(x: &[f64]) -> f64 {
    if x.is_empty() {
        return 0.0;
    }
    (x.iter().map(|v| v * v).sum::<f64>() / x.len() as f64).sqrt()
}

/// The sensor channels of the kept rows of a drive, one column each: what the fits and the
/// noise estimate read.
pub(crate) struct SensorColumns {
    pub z_s: Vec<f64>,
    pub z_us: Vec<f64>,
    pub z_def: Vec<f64>,
    pub zdd_s: Vec<f64>,
    pub zdd_us: Vec<f64>,
    pub force: Vec<f64>,
    /// True when z_s and z_us are measured on every row (else z_us = z_s − z_def was filled in).
    pub have_abs: bool,
}

impl SensorColumns {
    /// The columns of `rows`, in their order.
    pub fn of(rows: &[&DriveSample]) -> SensorColumns {
        let col = |f: fn(&DriveSample) -> f64| -> Vec<f64> { rows.iter().map(|s| f(s)).collect() };
        SensorColumns {
            z_s: col(|s| s.m.z_s_m),
            z_us: col(|s| s.m.unsprung_position_m()),
            z_def: col(|s| s.m.z_def_m),
            zdd_s: col(|s| s.m.zdd_s_mps2),
            zdd_us: col(|s| s.m.zdd_us_mps2),
            force: col(|s| s.m.f_damper_n),
            have_abs: rows
                .iter()
                .all(|s| s.m.z_us_m.is_finite() && s.m.z_s_m.is_finite()),
        }
    }
}

/// Sensor noise levels and the two checks they come with.
pub(crate) struct NoiseLevels {
    pub noise: SensorNoise,
    pub sprung_raw_rms: f64,
    pub acc_floor: f64,
}

/// Sensor noise levels from the road-free relations of the module docs (no road needed).
pub(crate) fn noise_levels(
    x: &SensorColumns,
    m_s: f64,
    k_s: f64,
    fs: f64,
    skip: usize,
) -> NoiseLevels {
    let n = x.z_def.len();
    let dt = 1.0 / fs;
    let (zdef, azs, azus, force) = (&x.z_def, &x.zdd_s, &x.zdd_us, &x.force);
    let pos = if x.have_abs {
        let r: Vec<f64> = (0..n).map(|i| x.z_s[i] - x.z_us[i] - zdef[i]).collect();
        let mean = r.iter().sum::<f64>() / n as f64;
        let c: Vec<f64> = r.iter().map(|v| v - mean).collect();
        rms(&c) / 3f64.sqrt()
    } else {
        let r: Vec<f64> = (1..n - 1)
            .map(|i| zdef[i + 1] - 2.0 * zdef[i] + zdef[i - 1] - dt * dt * (azs[i] - azus[i]))
            .collect();
        rms(&r) / 6f64.sqrt()
    };
    let f_floor = 0.6 * fs / 2.0;
    let hp = [
        Biquad::highpass(f_floor / fs, 0.541_196_100_146_197),
        Biquad::highpass(f_floor / fs, 1.306_562_964_876_376_7),
    ];
    let gain = noise_gain(&hp);
    let floor = |x: &[f64]| robust_sd(&cascade(&hp, x)[skip.min(n / 2)..]) / gain.sqrt();
    let force_floor = floor(force);
    let acc_floor = floor(azs);
    let raw: Vec<f64> = (0..n)
        .map(|i| azs[i] + (k_s * zdef[i] + force[i]) / m_s)
        .collect();
    let raw_mean = raw.iter().sum::<f64>() / n as f64;
    let raw_c: Vec<f64> = raw.iter().map(|v| v - raw_mean).collect();
    let raw_rms = rms(&raw_c);
    // In the high band the raw sprung residual is white noise of σ_a² + (k_s σ_p/m_s)² +
    // (σ_F/m_s)², whatever the road and the damper do. The force's own high band still holds
    // some of the damper's real response (rough roads at speed reach it), so its floor is an
    // upper bound, and the residual bounds it too: what the residual leaves after the position
    // and force parts is the accelerometer's.
    let room = (floor(&raw).powi(2) - (k_s * pos / m_s).powi(2)).max(0.0);
    let force_noise = force_floor.min(m_s * room.sqrt());
    let acc = (room - (force_noise / m_s).powi(2)).max(0.0).sqrt();
    NoiseLevels {
        noise: SensorNoise {
            pos_m: pos,
            acc_mps2: acc,
            force_n: force_noise,
        },
        sprung_raw_rms: raw_rms,
        acc_floor,
    }
}

/// Fits quarter-car parameters and sensor noise from a calibration drive with the true road.
///
/// Rows with a non-finite channel that the fit needs are dropped (the pre-filters restart after
/// a gap by treating the kept rows as contiguous, which is harmless for short gaps).
pub fn identify_quarter_car(
    samples: &[DriveSample],
    sample_rate_hz: f64,
) -> Result<QuarterCarIdentification> {
    check_range("sample_rate_hz", sample_rate_hz, 10.0, 1e6, "10 .. 1e6 Hz")?;
    let fs = sample_rate_hz;
    let dt = 1.0 / fs;
    let rows: Vec<&DriveSample> = samples
        .iter()
        .filter(|s| {
            let m = &s.m;
            m.z_def_m.is_finite()
                && m.zdd_s_mps2.is_finite()
                && m.zdd_us_mps2.is_finite()
                && m.f_damper_n.is_finite()
                && s.z_r_true_m.is_some_and(f64::is_finite)
                && (m.z_us_m.is_finite() || m.z_s_m.is_finite())
        })
        .collect();
    let n = rows.len();
    if n < 2000 {
        return Err(EstimatorError::NotEnoughData(format!(
            "{n} usable rows with z_r_true; identification needs ≥ 2000 (10 s at 200 Hz)"
        )));
    }
    let cols = SensorColumns::of(&rows);
    let (zus, zdef, azs, azus, force) = (
        &cols.z_us,
        &cols.z_def,
        &cols.zdd_s,
        &cols.zdd_us,
        &cols.force,
    );
    let tyre: Vec<f64> = zus
        .iter()
        .zip(rows.iter())
        .map(|(zu, s)| zu - s.z_r_true_m.unwrap_or(0.0))
        .collect();

    // Band-pass 0.2–30 Hz (30 Hz capped at 0.4 fs for low sample rates).
    let f_hi = 30.0_f64.min(0.4 * fs);
    let bp = [
        Biquad::highpass(0.2 / fs, std::f64::consts::FRAC_1_SQRT_2),
        Biquad::lowpass(f_hi / fs, std::f64::consts::FRAC_1_SQRT_2),
    ];
    let skip = (5.0 * fs) as usize; // filter transients
    let f_zdef = cascade(&bp, zdef);
    let f_azs = cascade(&bp, azs);
    let f_azus = cascade(&bp, azus);
    let f_force = cascade(&bp, force);
    let f_tyre = cascade(&bp, &tyre);

    let (th, sprung_fit) = regress(&[&f_zdef, &f_force], &f_azs, skip)?;
    let m_s = -1.0 / th[1];
    let k_s = th[0] / th[1];
    let (ps, tyre_fit) = regress(&[&f_zdef, &f_force, &f_azus], &f_tyre, skip)?;
    let k_t = 1.0 / ps[1];
    let k_s_tyre = ps[0] / ps[1];
    let m_us = -ps[2] / ps[1];
    // Deflection rate of the filtered deflection (the filter commutes with d/dt).
    let mut rate = vec![0.0; n];
    for i in 1..n - 1 {
        rate[i] = (f_zdef[i + 1] - f_zdef[i - 1]) / (2.0 * dt);
    }
    let (cd, damper_fit) = regress(&[&f_force], &rate, skip)?;
    let c = 1.0 / cd[0];

    let levels = noise_levels(&cols, m_s, k_s, fs, skip);
    let (noise, raw_rms, acc_floor) = (levels.noise, levels.sprung_raw_rms, levels.acc_floor);
    let params = QuarterCarParams::fixed_damping(m_s, m_us, k_s, k_t, c);
    params.validate().map_err(|e| {
        EstimatorError::Numerical(format!("identified parameters are not physical: {e}"))
    })?;
    noise.validate()?;
    Ok(QuarterCarIdentification {
        params,
        noise,
        sprung_fit,
        tyre_fit,
        damper_fit,
        k_s_from_tyre_n_per_m: k_s_tyre,
        sprung_residual_raw_rms_mps2: raw_rms,
        acc_noise_floor_mps2: acc_floor,
        samples_used: n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drive::Measurement;
    use crate::sim::rng::Rng;

    /// A calibration drive integrated here (RK4 at 1 kHz, kept every 5th step): the two-mass
    /// model with a linear damper on a random multisine road, plus white sensor noise.
    fn synthetic_cal(seconds: f64, noise: SensorNoise, seed: u64) -> Vec<DriveSample> {
        synthetic_cal_damping(seconds, noise, seed, &|_| 1500.0)
    }

    /// [`synthetic_cal`] with the damping `c(t)`, N·s/m.
    fn synthetic_cal_damping(
        seconds: f64,
        noise: SensorNoise,
        seed: u64,
        damping: &dyn Fn(f64) -> f64,
    ) -> Vec<DriveSample> {
        let (ms, mus, ks, kt) = (315.0, 37.5, 29_500.0, 210_000.0);
        let mut rng = Rng::new(seed);
        let comps: Vec<(f64, f64, f64)> = (1..=600)
            .map(|i| {
                let f = 0.05 * i as f64;
                // Roughly ISO-like: amplitude ∝ 1/f, ≈ 2 mm RMS above 1 Hz.
                let a = 1.2e-3 / f.max(1.0);
                (f, a, rng.uniform_range(0.0, std::f64::consts::TAU))
            })
            .collect();
        let road = |t: f64| -> (f64, f64) {
            comps.iter().fold((0.0, 0.0), |(z, zd), (f, a, p)| {
                let w = std::f64::consts::TAU * f;
                let (s, co) = (w * t + p).sin_cos();
                (z + a * s, zd + a * w * co)
            })
        };
        let rhs = |x: [f64; 4], t: f64| {
            let (zr, _) = road(t);
            let fd = damping(t) * (x[1] - x[3]);
            let def = x[0] - x[2];
            [
                x[1],
                (-ks * def - fd) / ms,
                x[3],
                (ks * def + fd - kt * (x[2] - zr)) / mus,
            ]
        };
        let h = 1e-3;
        let mut x = [0.0; 4];
        let mut out = Vec::new();
        let mut nrng = Rng::new(seed + 1);
        let steps = (seconds / h) as usize;
        for k in 0..=steps {
            let t = k as f64 * h;
            if k % 5 == 0 {
                let (zr, _) = road(t);
                let def = x[0] - x[2];
                let fd = damping(t) * (x[1] - x[3]);
                let mut g = || nrng.gaussian();
                let m = Measurement {
                    t_s: t,
                    v_mps: 8.0,
                    z_s_m: x[0] + noise.pos_m * g(),
                    z_us_m: x[2] + noise.pos_m * g(),
                    z_def_m: def + noise.pos_m * g(),
                    zdd_s_mps2: (-ks * def - fd) / ms + noise.acc_mps2 * g(),
                    zdd_us_mps2: (ks * def + fd - kt * (x[2] - zr)) / mus + noise.acc_mps2 * g(),
                    f_damper_n: fd + noise.force_n * g(),
                };
                out.push(DriveSample {
                    m,
                    z_r_true_m: Some(zr),
                    class_true: None,
                });
            }
            let add = |a: [f64; 4], b: [f64; 4], s: f64| {
                [
                    a[0] + b[0] * s,
                    a[1] + b[1] * s,
                    a[2] + b[2] * s,
                    a[3] + b[3] * s,
                ]
            };
            let k1 = rhs(x, t);
            let k2 = rhs(add(x, k1, h / 2.0), t + h / 2.0);
            let k3 = rhs(add(x, k2, h / 2.0), t + h / 2.0);
            let k4 = rhs(add(x, k3, h), t + h);
            for i in 0..4 {
                x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
        }
        out
    }

    #[test]
    fn recovers_parameters_and_noise_from_a_noisy_calibration_drive() {
        let data = synthetic_cal(60.0, SensorNoise::REALISTIC, 3);
        let id = identify_quarter_car(&data, 200.0).unwrap();
        let p = &id.params;
        let within = |name: &str, got: f64, want: f64, tol: f64| {
            assert!(
                (got / want - 1.0).abs() < tol,
                "{name}: {got} vs {want} ({id:?})"
            );
        };
        within("m_s", p.m_s_kg, 315.0, 0.05);
        within("m_us", p.m_us_kg, 37.5, 0.05);
        within("k_s", p.k_s_n_per_m, 29_500.0, 0.05);
        within("k_t", p.k_t_n_per_m, 210_000.0, 0.05);
        within("c", p.c_nominal_ns_per_m, 1500.0, 0.05);
        within("k_s (tyre)", id.k_s_from_tyre_n_per_m, 29_500.0, 0.05);
        within("pos noise", id.noise.pos_m, 1e-4, 0.1);
        within("acc noise", id.noise.acc_mps2, 0.02, 0.2);
        within("force noise", id.noise.force_n, 2.0, 0.2);
        assert!(id.sprung_fit.r_squared > 0.99, "{:?}", id.sprung_fit);
        assert!(id.acc_noise_floor_mps2 >= 0.9 * id.noise.acc_mps2, "{id:?}");
    }

    #[test]
    fn switched_damping_does_not_read_as_sensor_noise() {
        // A semi-active damper switching 600 ↔ 3000 N·s/m every 0.25 s steps the force by up
        // to a few hundred newtons: each step is a burst of real signal in the band the force's
        // noise is read in. The root mean square there read the force's 2 N as 6.7 N (and left
        // nothing of the residual to the accelerometers); the median reads 2.8 N. The bursts
        // cover about a tenth of the samples here, enough to move a median a little.
        let switched = |t: f64| {
            if ((t / 0.25) as u64).is_multiple_of(2) {
                600.0
            } else {
                3000.0
            }
        };
        let data = synthetic_cal_damping(60.0, SensorNoise::REALISTIC, 5, &switched);
        let id = identify_quarter_car(&data, 200.0).unwrap();
        let n = &id.noise;
        assert!(n.force_n > 1.8 && n.force_n < 3.0, "{n:?}");
        assert!((n.acc_mps2 / 0.02 - 1.0).abs() < 0.3, "{n:?}");
        assert!((n.pos_m / 1e-4 - 1.0).abs() < 0.1, "{n:?}");
    }

    #[test]
    fn refuses_drives_without_truth() {
        let mut data = synthetic_cal(12.0, SensorNoise::REALISTIC, 4);
        for s in &mut data {
            s.z_r_true_m = None;
        }
        assert!(matches!(
            identify_quarter_car(&data, 200.0),
            Err(EstimatorError::NotEnoughData(_))
        ));
    }

    #[test]
    fn recovers_the_crate_simulators_parameters_from_its_calibration_drive() {
        // The crate's own RK4 simulator (independent of the synthetic drive above), suv preset.
        let v = crate::vehicle::VehicleConfig::preset("suv").unwrap();
        let spec = crate::sim::scenario::build_scenario("calibration", &v, 21).unwrap();
        let opts = crate::sim::quarter_car::SimulationOptions::noisy(SensorNoise::REALISTIC, 22);
        let drive = crate::sim::quarter_car::simulate(&spec, &v.quarter_car, &opts, None).unwrap();
        let id = identify_quarter_car(&drive.samples, drive.sample_rate_hz).unwrap();
        let (p, q) = (&id.params, &v.quarter_car);
        for (name, got, want) in [
            ("m_s", p.m_s_kg, q.m_s_kg),
            ("m_us", p.m_us_kg, q.m_us_kg),
            ("k_s", p.k_s_n_per_m, q.k_s_n_per_m),
            ("k_t", p.k_t_n_per_m, q.k_t_n_per_m),
            ("c", p.c_nominal_ns_per_m, q.c_nominal_ns_per_m),
        ] {
            assert!((got / want - 1.0).abs() < 0.05, "{name}: {got} vs {want}");
        }
        assert!((id.noise.pos_m / 1e-4 - 1.0).abs() < 0.1, "{:?}", id.noise);
        assert!(
            (id.noise.acc_mps2 / 0.02 - 1.0).abs() < 0.2,
            "{:?}",
            id.noise
        );
        assert!((id.noise.force_n / 2.0 - 1.0).abs() < 0.3, "{:?}", id.noise);
    }
}
