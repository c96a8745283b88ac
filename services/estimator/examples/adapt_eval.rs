//! Evaluation of the online sprung-mass adaptation (issue 8, item 2) on simulated drives.
//!
//! ```text
//! cargo run --release -p roadprof-estimator --example adapt_eval -- \
//!     [--vehicles sedan,suv] [--scenarios urban,highway,random-iso] [--seeds 1,2,3] [--logu]
//!     [--grid N]
//! cargo run --release -p roadprof-estimator --example adapt_eval -- --startup
//! ```
//!
//! `--grid N` tabulates Φ at N values of 1/m_s instead of the default; `--startup` times the
//! observer's construction (sedan, 200 Hz and 1 kHz, with and without the adaptation's table).
//!
//! For every car preset, scenario and seed the drive is simulated with the car changed after
//! calibration (sprung mass −10, 0, +20, +35 %; tyre stiffness ±15 %), with realistic sensor
//! noise, and replayed three ways with the calibrated car: `fixed` (no adaptation, the calibrated
//! model), `adapt` (the defaults: online m_s adaptation and wheel refit) and `oracle` (no adaptation, the observer
//! built with the true changed car: what a perfect adaptation could give). Per condition the
//! seeds are pooled: exact accuracy, median signed Gd(n0) error in classes (log4(Ĝd/Gd), the
//! road's true Gd(n0) at its class centre unless `--logu`, where segments lie anywhere in their
//! class and only accuracy is scored), and for `adapt` the time until m̂_s stays within 5 % of
//! the truth, its median and 90th-percentile error over the second half of the drive, and the
//! adaptation resets.

use roadprof_estimator::classify::{SpatialClassifier, SpatialClassifierSettings};
use roadprof_estimator::drive::DriveSample;
use roadprof_estimator::methods::{MethodSettings, ObserverDesign, ObserverMethod};
use roadprof_estimator::observe::{KalmanObserver, KalmanSettings};
use roadprof_estimator::pipeline::{Estimate, Pipeline};
use roadprof_estimator::sim::{
    GdChoice, ScenarioOptions, SimulationOptions, build_scenario_with, simulate,
};
use roadprof_estimator::vehicle::{SensorNoise, VehicleConfig};

struct Outcome {
    right: usize,
    scored: usize,
    log4_err: Vec<f64>,
    m_s: Vec<(f64, f64)>,
    resets: u64,
}

fn replay(vehicle: &VehicleConfig, ks: &KalmanSettings, drive: &[DriveSample]) -> Outcome {
    // As the methods build it: the online wheel refit around the observer when enabled.
    let mut settings = MethodSettings::default();
    settings.observer.kalman = ks.clone();
    let obs = ObserverDesign::new(ObserverMethod::Kalman, vehicle, &settings)
        .unwrap_or_else(|e| panic!("observer: {e}"))
        .observer();
    let cls = SpatialClassifier::new(
        &SpatialClassifierSettings::default(),
        vehicle.sample_rate_hz,
    )
    .unwrap_or_else(|e| panic!("classifier: {e}"));
    let mut pipe = Pipeline::new(obs, Box::new(cls));
    let mut est: Vec<Estimate> = Vec::with_capacity(drive.len());
    for s in drive {
        if let Some(e) = pipe.push(&s.m) {
            est.push(e);
        }
    }
    pipe.finish(&mut |e| est.push(e));
    let mut out = Outcome {
        right: 0,
        scored: 0,
        log4_err: Vec::new(),
        m_s: Vec::with_capacity(est.len()),
        resets: pipe.observer().health().adaptation_resets,
    };
    for (s, e) in drive.iter().zip(&est) {
        out.m_s.push((e.t_s, e.m_s_kg));
        let Some(truth) = s.class_true else { continue };
        out.scored += 1;
        out.right += usize::from(e.roughness.class == Some(truth));
        if e.roughness.class.is_some() && e.roughness.gd_n0_m3 > 0.0 {
            out.log4_err
                .push((e.roughness.gd_n0_m3 / truth.gd_geometric_mean_m3()).ln() / 4f64.ln());
        }
    }
    out
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

#[derive(Default)]
struct Pool {
    right: [usize; 3],
    scored: [usize; 3],
    err: [Vec<f64>; 3],
    conv_s: Vec<f64>,
    steady: Vec<f64>,
    resets: u64,
}

fn main() {
    let list = |s: &str| s.split(',').map(str::to_string).collect::<Vec<_>>();
    let mut vehicles = list("sedan,suv");
    let mut scenarios = list("urban,highway,random-iso");
    let mut seeds: Vec<u64> = vec![1, 2, 3];
    let mut gd = GdChoice::GeometricMean;
    let mut grid = KalmanSettings::default().mass_adaptation.grid_points;
    let mut it = std::env::args().skip(1);
    while let Some(x) = it.next() {
        let mut val = || it.next().unwrap_or_default();
        match x.as_str() {
            "--vehicles" => vehicles = list(&val()),
            "--scenarios" => scenarios = list(&val()),
            "--seeds" => seeds = val().split(',').filter_map(|s| s.parse().ok()).collect(),
            "--logu" => gd = GdChoice::LogUniform,
            "--grid" => grid = val().parse().unwrap_or(9),
            "--startup" => return startup(),
            other => panic!("unknown argument {other}"),
        }
    }
    // (label, m_s factor, k_t factor)
    let conditions: [(&str, f64, f64); 6] = [
        ("m_s −10 %", 0.9, 1.0),
        ("nominal", 1.0, 1.0),
        ("m_s +20 %", 1.2, 1.0),
        ("m_s +35 %", 1.35, 1.0),
        ("k_t −15 %", 1.0, 0.85),
        ("k_t +15 %", 1.0, 1.15),
    ];
    let mut adapt = KalmanSettings::default();
    adapt.mass_adaptation.grid_points = grid;
    let mut fixed = KalmanSettings::default();
    fixed.mass_adaptation.enabled = false;
    fixed.wheel_refit.enabled = false;
    println!(
        "| car | drive | condition | acc fixed % | acc adapt % | acc oracle % | Gd bias fixed | Gd bias adapt | Gd bias oracle | m̂ within 5 % after s | m̂ err median % | m̂ |err| p90 % | resets |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for name in &vehicles {
        let mut cal = VehicleConfig::preset(name).unwrap_or_else(|e| panic!("{e}"));
        cal.noise = SensorNoise::REALISTIC;
        for scenario in &scenarios {
            for &(label, fm, fk) in &conditions {
                let mut truth = cal.clone();
                truth.quarter_car.m_s_kg *= fm;
                truth.quarter_car.k_t_n_per_m *= fk;
                let mut pool = Pool::default();
                for &seed in &seeds {
                    let spec = build_scenario_with(
                        scenario,
                        &cal,
                        seed,
                        &ScenarioOptions {
                            gd_choice: gd,
                            ..ScenarioOptions::default()
                        },
                    )
                    .unwrap_or_else(|e| panic!("{e}"));
                    let opts = SimulationOptions::noisy(SensorNoise::REALISTIC, seed + 1000);
                    let drive = simulate(&spec, &truth.quarter_car, &opts, None)
                        .unwrap_or_else(|e| panic!("{e}"));
                    let runs = [
                        replay(&cal, &fixed, &drive.samples),
                        replay(&cal, &adapt, &drive.samples),
                        replay(&truth, &fixed, &drive.samples),
                    ];
                    for (i, r) in runs.iter().enumerate() {
                        pool.right[i] += r.right;
                        pool.scored[i] += r.scored;
                        pool.err[i].extend_from_slice(&r.log4_err);
                    }
                    let m_true = truth.quarter_car.m_s_kg;
                    let m = &runs[1].m_s;
                    let rel = |x: f64| x / m_true - 1.0;
                    let last_out = m.iter().rposition(|&(_, x)| rel(x).abs() > 0.05);
                    pool.conv_s.push(match last_out {
                        None => 0.0,
                        Some(i) if i + 1 < m.len() => m[i + 1].0 - m[0].0,
                        Some(_) => f64::INFINITY,
                    });
                    pool.steady
                        .extend(m[m.len() / 2..].iter().map(|&(_, x)| 100.0 * rel(x)));
                    pool.resets += runs[1].resets;
                }
                let acc = |i: usize| 100.0 * pool.right[i] as f64 / pool.scored[i].max(1) as f64;
                let mut bias = [0.0; 3];
                for (i, b) in bias.iter_mut().enumerate() {
                    *b = median(&mut pool.err[i]);
                }
                let conv = pool.conv_s.iter().copied().fold(0.0, f64::max);
                let mut abs: Vec<f64> = pool.steady.iter().map(|x| x.abs()).collect();
                let bias_cell = |b: f64| {
                    if gd == GdChoice::GeometricMean {
                        format!("{b:+.3}")
                    } else {
                        "–".to_string()
                    }
                };
                println!(
                    "| {name} | {scenario} | {label} | {:.2} | {:.2} | {:.2} | {} | {} | {} | {:.1} | {:+.1} | {:.1} | {} |",
                    acc(0),
                    acc(1),
                    acc(2),
                    bias_cell(bias[0]),
                    bias_cell(bias[1]),
                    bias_cell(bias[2]),
                    conv,
                    median(&mut pool.steady),
                    quantile(&mut abs, 0.9),
                    pool.resets
                );
            }
        }
    }
}

/// Construction time of the observer (median of 5), with and without the mass table.
fn startup() {
    for rate in [200.0, 1000.0] {
        for enabled in [false, true] {
            let mut v = VehicleConfig::preset("sedan").unwrap_or_else(|e| panic!("{e}"));
            v.noise = SensorNoise::REALISTIC;
            v.sample_rate_hz = rate;
            let mut s = KalmanSettings::default();
            s.mass_adaptation.enabled = enabled;
            let mut t: Vec<f64> = (0..5)
                .map(|_| {
                    let t0 = std::time::Instant::now();
                    let o = KalmanObserver::new(&v, &s).unwrap_or_else(|e| panic!("{e}"));
                    std::hint::black_box(&o);
                    t0.elapsed().as_secs_f64()
                })
                .collect();
            println!(
                "{rate} Hz, adaptation {enabled}: {:.1} ms",
                1e3 * median(&mut t)
            );
        }
    }
}
