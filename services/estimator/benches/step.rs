//! Cost of one sample of the paper's observer (`YkObserver::step`) at nQ = 2 and the default
//! nQ = 12, and of one whole observer + classifier step for each method pair.
//!
//! Run: `cargo bench -p roadprof-estimator --bench step`. Target: < 250 ns per step.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use roadprof_estimator::drive::Measurement;
use roadprof_estimator::identify::{arx_from_quarter_car, simulate_arx};
use roadprof_estimator::methods::{
    ClassifierMethod, MethodSettings, ObserverMethod, build_pipeline,
};
use roadprof_estimator::model::OutputSignal;
use roadprof_estimator::observe::{PaperObserverSettings, SensorAlignment, YkObserver};
use roadprof_estimator::pipeline::RoadObserver;
use roadprof_estimator::sim::{SimulationOptions, build_scenario, simulate};
use roadprof_estimator::vehicle::SensorNoise;
use roadprof_estimator::vehicle::VehicleConfig;

fn bench_step(c: &mut Criterion) {
    let car = match VehicleConfig::preset("sedan") {
        Ok(v) => v.quarter_car,
        Err(e) => panic!("preset: {e}"),
    };
    let model = match arx_from_quarter_car(&car, 1500.0, 200.0, OutputSignal::default()) {
        Ok(m) => m,
        Err(e) => panic!("model: {e}"),
    };
    // A two-tone road, so that the adaptation is busy (not converged to a fixed point).
    let n = 4096;
    let road: Vec<f64> = (0..n)
        .map(|k| {
            let t = k as f64 / 200.0;
            0.05 * (std::f64::consts::TAU * 3.0 * t).sin()
                + 0.02 * (std::f64::consts::TAU * 11.0 * t).sin()
        })
        .collect();
    let y = simulate_arx(&model, &road);
    let samples: Vec<Measurement> = y
        .iter()
        .map(|&v| Measurement {
            z_s_m: v,
            z_us_m: 0.0,
            z_def_m: v,
            ..Measurement::default()
        })
        .collect();
    for n_q in [2usize, 12] {
        let settings = PaperObserverSettings {
            n_q,
            ..PaperObserverSettings::default()
        };
        let mut obs = match YkObserver::new(&model, &settings) {
            Ok(o) => o,
            Err(e) => panic!("observer: {e}"),
        };
        let mut k = 0usize;
        c.bench_function(&format!("yk_observer_step_nq{n_q}"), |b| {
            b.iter(|| {
                let out = obs.step(black_box(&samples[k & (n - 1)]));
                k = k.wrapping_add(1);
                black_box(out)
            })
        });
    }
}

/// One sample through observer + classifier (`Pipeline::push`) for every method pair, on a
/// simulated noisy drive (the per-sample cost that replay and the services pay).
fn bench_pipeline(c: &mut Criterion) {
    let vehicle = match VehicleConfig::preset("sedan") {
        Ok(v) => v,
        Err(e) => panic!("preset: {e}"),
    };
    let spec = match build_scenario("random-iso", &vehicle, 9) {
        Ok(s) => s,
        Err(e) => panic!("scenario: {e}"),
    };
    let options = SimulationOptions::noisy(SensorNoise::REALISTIC, 9);
    let drive = match simulate(&spec, &vehicle.quarter_car, &options, None) {
        Ok(d) => d,
        Err(e) => panic!("simulate: {e}"),
    };
    let samples: Vec<Measurement> = drive.samples.iter().map(|s| s.m).collect();
    let defaults = MethodSettings::default();
    // Free-running, the default pipeline waits for its wheel-refit worker at the end of every
    // 120 s block of samples (a few hundred microseconds of bench time later, where a live drive
    // gives it 2 s): `_fixed_wheel` is the per-sample path alone.
    let mut fixed_wheel = MethodSettings::default();
    fixed_wheel.observer.kalman.wheel_refit.enabled = false;
    // A car whose channels the vehicle file corrects (the force 1 sample late, the deflection
    // on a linkage): `_aligned` adds the correction in front of the observer, on the same drive
    // read through that installation (corrected, it is the drive again; uncorrected, the
    // mismatch made the filter diverge and reset every 26 s, which is not the per-sample path).
    const LINKAGE: f64 = 0.7;
    let installed_samples: Vec<Measurement> = samples
        .iter()
        .enumerate()
        .map(|(i, m)| Measurement {
            z_def_m: m.z_def_m * LINKAGE,
            f_damper_n: samples[i.saturating_sub(1)].f_damper_n,
            ..*m
        })
        .collect();
    let installed = VehicleConfig {
        sensors: SensorAlignment {
            deflection_scale: LINKAGE,
            f_damper_lag_samples: 1,
            ..SensorAlignment::IDENTITY
        },
        ..vehicle.clone()
    };
    for (observer, classifier, settings, car, samples, suffix) in [
        (
            ObserverMethod::Paper,
            ClassifierMethod::Paper,
            &defaults,
            &vehicle,
            &samples,
            "",
        ),
        (
            ObserverMethod::Kalman,
            ClassifierMethod::Spatial,
            &defaults,
            &vehicle,
            &samples,
            "",
        ),
        (
            ObserverMethod::Kalman,
            ClassifierMethod::Spatial,
            &fixed_wheel,
            &vehicle,
            &samples,
            "_fixed_wheel",
        ),
        (
            ObserverMethod::Kalman,
            ClassifierMethod::Spatial,
            &fixed_wheel,
            &installed,
            &installed_samples,
            "_fixed_wheel_aligned",
        ),
        (
            ObserverMethod::Kalman,
            ClassifierMethod::Welch,
            &defaults,
            &vehicle,
            &samples,
            "",
        ),
    ] {
        let mut pipeline = match build_pipeline(observer, classifier, car, settings) {
            Ok(p) => p,
            Err(e) => panic!("pipeline: {e}"),
        };
        let mut k = 0usize;
        c.bench_function(
            &format!("pipeline_push_{observer}_{classifier}{suffix}"),
            |b| {
                b.iter(|| {
                    // Time keeps increasing across laps of the drive so the classifier's distance
                    // grid never sees time run backwards.
                    let lap = (k / samples.len()) as f64 * spec.duration_s;
                    let mut m = samples[k % samples.len()];
                    m.t_s += lap + 1.0;
                    k = k.wrapping_add(1);
                    black_box(pipeline.push(black_box(&m)))
                })
            },
        );
    }
}

criterion_group!(benches, bench_step, bench_pipeline);
criterion_main!(benches);
