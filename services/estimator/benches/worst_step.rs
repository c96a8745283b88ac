//! Worst-case work per sample of the default method (issue 11: worst step ≤ 5 × the mean step).
//!
//! A mean from a throughput run hides the steps that close a block of the spatial classifier
//! (change detection, the waviness and level fits). This benchmark finds them and times them
//! alone: a pre-pass clones the state before every step of a simulated noisy drive (sedan,
//! `random-iso`, 200 Hz, 60 s) and times each step on its clone (the fastest of a few repeats,
//! so a pre-emption of the machine does not pick the wrong step); criterion then measures the
//! slowest step found and a typical one, each on a fresh clone of the state before it. The
//! Kalman observer's step does the same work on every sample (its gains are designed
//! beforehand), so one figure says it.
//!
//! Run: `cargo bench -p roadprof-estimator --bench worst_step`. It prints the pre-pass's mean,
//! p99 and worst step beside criterion's figures.

use std::hint::black_box;
use std::time::Instant;

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use roadprof_estimator::classify::{SpatialClassifier, SpatialClassifierSettings};
use roadprof_estimator::drive::Measurement;
use roadprof_estimator::observe::{KalmanObserver, KalmanSettings};
use roadprof_estimator::pipeline::{ClassifierInput, RoadObserver, RoughnessClassifier};
use roadprof_estimator::sim::{SimulationOptions, build_scenario, simulate};
use roadprof_estimator::vehicle::{SensorNoise, VehicleConfig};

/// Samples of the drive (60 s at 200 Hz).
const SAMPLES: usize = 12_000;
/// Steps skipped before the search (the first segment's start-up).
const WARM_UP: usize = 1_000;
/// Repeats per step in the pre-pass.
const REPEATS: usize = 5;

fn ok<T, E: std::fmt::Display>(r: Result<T, E>, what: &str) -> T {
    match r {
        Ok(v) => v,
        Err(e) => panic!("{what}: {e}"),
    }
}

/// The drive's measurements, the classifier's inputs (the Kalman observer's road estimate,
/// chained directly as in the `robust` bench) and a fresh observer.
fn classifier_inputs(
    vehicle: &VehicleConfig,
) -> (Vec<ClassifierInput>, KalmanObserver, Vec<Measurement>) {
    let spec = ok(build_scenario("random-iso", vehicle, 1), "scenario");
    let opts = SimulationOptions {
        noise: SensorNoise::REALISTIC,
        ..SimulationOptions::default()
    };
    let drive = ok(
        simulate(&spec, &vehicle.quarter_car, &opts, None),
        "simulate",
    );
    let measurements: Vec<_> = drive.samples.iter().take(SAMPLES).map(|s| s.m).collect();
    let mut observer = ok(
        KalmanObserver::new(vehicle, &KalmanSettings::default()),
        "observer",
    );
    let fresh = observer.clone();
    let mut inputs = Vec::with_capacity(measurements.len());
    for m in &measurements {
        if let Some(road) = observer.step(m) {
            inputs.push(ClassifierInput {
                t_s: m.t_s,
                v_mps: m.v_mps,
                road,
            });
        }
    }
    (inputs, fresh, measurements)
}

/// Nanoseconds of the fastest of `REPEATS` runs of `step` on clones of `state`.
fn fastest<S: Clone>(state: &S, mut step: impl FnMut(&mut S)) -> f64 {
    let mut best = f64::INFINITY;
    for _ in 0..REPEATS {
        let mut s = state.clone();
        let t = Instant::now();
        step(&mut s);
        best = best.min(t.elapsed().as_nanos() as f64);
    }
    best
}

fn bench_worst(c: &mut Criterion) {
    let mut vehicle = ok(VehicleConfig::preset("sedan"), "preset");
    vehicle.noise = SensorNoise::REALISTIC;
    let (inputs, observer, measurements) = classifier_inputs(&vehicle);
    let mut classifier = ok(
        SpatialClassifier::new(
            &SpatialClassifierSettings::default(),
            vehicle.sample_rate_hz,
        ),
        "classifier",
    );
    for input in &inputs[..WARM_UP] {
        black_box(classifier.step(input));
    }
    // Pre-pass: every step timed alone on a clone of the state before it.
    let mut times = Vec::with_capacity(inputs.len() - WARM_UP);
    let (mut worst_ns, mut worst_at, mut worst_state) = (0.0, WARM_UP, classifier.clone());
    for (k, input) in inputs.iter().enumerate().skip(WARM_UP) {
        let ns = fastest(&classifier, |s| {
            black_box(s.step(input));
        });
        if ns > worst_ns {
            (worst_ns, worst_at, worst_state) = (ns, k, classifier.clone());
        }
        times.push(ns);
        black_box(classifier.step(input));
    }
    let mean = times.iter().sum::<f64>() / times.len() as f64;
    let mut sorted = times.clone();
    sorted.sort_by(f64::total_cmp);
    let p99 = sorted[(sorted.len() * 99) / 100];
    let median_at = WARM_UP
        + times
            .iter()
            .position(|&t| t == sorted[sorted.len() / 2])
            .unwrap_or(0);
    eprintln!(
        "spatial classifier, pre-pass over {} steps: mean {mean:.0} ns, p99 {p99:.0} ns, worst {worst_ns:.0} ns (step {worst_at}), worst/mean {:.1}",
        times.len(),
        worst_ns / mean
    );
    // The mean step of observer + classifier chained, from whole-drive loops (the fastest of
    // a few, on fresh states), and the observer's own mean.
    let (mut chain_ns, mut observer_ns) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..REPEATS {
        let mut o = observer.clone();
        let mut c = ok(
            SpatialClassifier::new(
                &SpatialClassifierSettings::default(),
                vehicle.sample_rate_hz,
            ),
            "classifier",
        );
        let t = Instant::now();
        for m in &measurements {
            if let Some(road) = o.step(m) {
                black_box(c.step(&ClassifierInput {
                    t_s: m.t_s,
                    v_mps: m.v_mps,
                    road,
                }));
            }
        }
        chain_ns = chain_ns.min(t.elapsed().as_nanos() as f64 / measurements.len() as f64);
        let mut o = observer.clone();
        let t = Instant::now();
        for m in &measurements {
            black_box(o.step(m));
        }
        observer_ns = observer_ns.min(t.elapsed().as_nanos() as f64 / measurements.len() as f64);
    }
    eprintln!(
        "kalman + spatial: mean step {chain_ns:.0} ns (kalman alone {observer_ns:.0} ns); worst step ≈ kalman + the classifier's worst = {:.0} ns = {:.1} × the mean (target ≤ 5)",
        observer_ns + worst_ns,
        (observer_ns + worst_ns) / chain_ns
    );
    let mut typical_state = ok(
        SpatialClassifier::new(
            &SpatialClassifierSettings::default(),
            vehicle.sample_rate_hz,
        ),
        "classifier",
    );
    for input in &inputs[..median_at] {
        black_box(typical_state.step(input));
    }

    let mut group = c.benchmark_group("worst_step");
    group.bench_function("spatial_worst", |b| {
        b.iter_batched_ref(
            || worst_state.clone(),
            |s| black_box(s.step(&inputs[worst_at])),
            BatchSize::PerIteration,
        )
    });
    group.bench_function("spatial_typical", |b| {
        b.iter_batched_ref(
            || typical_state.clone(),
            |s| black_box(s.step(&inputs[median_at])),
            BatchSize::PerIteration,
        )
    });
    // The observer: its step at the middle of the drive, on a clone of the state there.
    let mut obs = observer;
    let mid = measurements.len() / 2;
    for m in &measurements[..mid] {
        black_box(obs.step(m));
    }
    group.bench_function("kalman_step", |b| {
        b.iter_batched_ref(
            || obs.clone(),
            |o| black_box(o.step(&measurements[mid])),
            BatchSize::PerIteration,
        )
    });
    group.finish();
}

criterion_group!(benches, bench_worst);
criterion_main!(benches);
