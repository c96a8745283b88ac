//! Time to design the default observer (Kalman: Riccati solutions and smoother gains over the
//! speed grid, the sprung-mass tables) and classifier (spatial) for one vehicle, at 200 Hz and
//! 1 kHz: what a service does once before it says it is ready.
//!
//! Run: `cargo bench -p roadprof-estimator --bench design`. Target (issue 11): ≤ 50 ms at 1 kHz.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use roadprof_estimator::methods::{
    ClassifierDesign, ClassifierMethod, MethodSettings, ObserverDesign, ObserverMethod,
};
use roadprof_estimator::vehicle::VehicleConfig;

fn bench_design(c: &mut Criterion) {
    let settings = MethodSettings::default();
    let mut group = c.benchmark_group("design");
    group.sample_size(10);
    for rate in [200.0, 1000.0] {
        let mut vehicle = match VehicleConfig::preset("sedan") {
            Ok(v) => v,
            Err(e) => panic!("preset: {e}"),
        };
        vehicle.sample_rate_hz = rate;
        group.bench_function(format!("kalman_{rate}hz"), |b| {
            b.iter(|| {
                match ObserverDesign::new(ObserverMethod::Kalman, black_box(&vehicle), &settings) {
                    Ok(d) => d,
                    Err(e) => panic!("design: {e}"),
                }
            })
        });
        group.bench_function(format!("spatial_{rate}hz"), |b| {
            b.iter(|| {
                match ClassifierDesign::new(
                    ClassifierMethod::Spatial,
                    black_box(&vehicle),
                    &settings,
                ) {
                    Ok(d) => d,
                    Err(e) => panic!("design: {e}"),
                }
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench_design);
criterion_main!(benches);
