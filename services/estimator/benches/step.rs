//! Cost of one sample of the paper's observer (`YkObserver::step`) at the default nQ = 12.
//!
//! Run: `cargo bench -p roadprof-estimator --bench step`. Target: < 250 ns per step.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use roadprof_estimator::arx::{arx_from_quarter_car, simulate_arx};
use roadprof_estimator::drive::Measurement;
use roadprof_estimator::model::OutputSignal;
use roadprof_estimator::pipeline::RoadObserver;
use roadprof_estimator::vehicle::VehicleConfig;
use roadprof_estimator::yk_observer::{PaperObserverSettings, YkObserver};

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

criterion_group!(benches, bench_step);
criterion_main!(benches);
