//! Throughput of the noise-robust estimator: the Kalman observer alone, the spatial classifier
//! alone, and the two chained (default look-ahead and strictly causal), on a simulated noisy
//! random-ISO drive of the sedan.
//!
//! Run: `cargo bench -p roadprof-estimator --bench robust`. Target: ≥ 1 million samples/s for
//! observer + classifier on one thread (criterion reports elements/s).

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use roadprof_estimator::classify::{SpatialClassifier, SpatialClassifierSettings};
use roadprof_estimator::drive::DriveSample;
use roadprof_estimator::observe::{KalmanObserver, KalmanSettings};
use roadprof_estimator::pipeline::{
    ClassifierInput, RoadObserver, RoadOutput, RoughnessClassifier,
};
use roadprof_estimator::sim::{SimulationOptions, build_scenario, simulate};
use roadprof_estimator::vehicle::{SensorNoise, VehicleConfig};

fn drive(vehicle: &VehicleConfig) -> Vec<DriveSample> {
    let spec = match build_scenario("random-iso", vehicle, 1) {
        Ok(s) => s,
        Err(e) => panic!("scenario: {e}"),
    };
    let opts = SimulationOptions {
        noise: SensorNoise::REALISTIC,
        ..SimulationOptions::default()
    };
    match simulate(&spec, &vehicle.quarter_car, &opts, None) {
        // 20 000 samples (100 s) are plenty for a steady per-sample figure.
        Ok(d) => d.samples.into_iter().take(20_000).collect(),
        Err(e) => panic!("simulate: {e}"),
    }
}

fn bench_robust(c: &mut Criterion) {
    let mut vehicle = match VehicleConfig::preset("sedan") {
        Ok(v) => v,
        Err(e) => panic!("preset: {e}"),
    };
    vehicle.noise = SensorNoise::REALISTIC;
    let samples = drive(&vehicle);
    let n = samples.len() as u64;
    let mut group = c.benchmark_group("robust");
    group.throughput(Throughput::Elements(n));
    group.sample_size(20);

    let observer = |ks: &KalmanSettings| match KalmanObserver::new(&vehicle, ks) {
        Ok(o) => o,
        Err(e) => panic!("observer: {e}"),
    };
    let classifier = |cs: &SpatialClassifierSettings| match SpatialClassifier::new(cs, 200.0) {
        Ok(c) => c,
        Err(e) => panic!("classifier: {e}"),
    };

    group.bench_function("kalman_observer", |b| {
        let mut obs = observer(&KalmanSettings::default());
        b.iter(|| {
            let mut acc = 0.0;
            for s in &samples {
                if let Some(r) = obs.step(black_box(&s.m)) {
                    acc += r.z_r_hat_m;
                }
            }
            black_box(acc)
        })
    });

    let roads: Vec<ClassifierInput> = samples
        .iter()
        .map(|s| ClassifierInput {
            t_s: s.m.t_s,
            v_mps: s.m.v_mps,
            road: RoadOutput {
                z_r_hat_m: s.z_r_true_m.unwrap_or(0.0),
                valid: true,
            },
        })
        .collect();
    group.bench_function("spatial_classifier", |b| {
        let mut cls = classifier(&SpatialClassifierSettings::default());
        b.iter(|| {
            let mut acc = 0.0;
            for r in &roads {
                if let Some(o) = cls.step(black_box(r)) {
                    acc += o.gd_n0_m3;
                }
            }
            black_box(acc)
        })
    });

    for (name, lag_obs, lag_cls) in [
        ("kalman_spatial_default", None, None),
        ("kalman_spatial_causal", Some(0.0), Some(0.0)),
    ] {
        let mut ks = KalmanSettings::default();
        let mut cs = SpatialClassifierSettings::default();
        if let (Some(a), Some(b)) = (lag_obs, lag_cls) {
            ks.smoother_lag_s = a;
            cs.lookahead_s = b;
        }
        // Chained directly (the pipeline's alignment queues are measured by the `step` bench).
        group.bench_function(name, |b| {
            let mut obs = observer(&ks);
            let mut cls = classifier(&cs);
            b.iter(|| {
                let mut acc = 0.0;
                for s in &samples {
                    if let Some(road) = obs.step(black_box(&s.m)) {
                        let input = ClassifierInput {
                            t_s: s.m.t_s,
                            v_mps: s.m.v_mps,
                            road,
                        };
                        if let Some(o) = cls.step(&input) {
                            acc += o.gd_n0_m3;
                        }
                    }
                }
                black_box(acc)
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench_robust);
criterion_main!(benches);
