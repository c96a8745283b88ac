//! Time to design the default observer (Kalman: Riccati solutions and smoother gains over the
//! speed grid, the sprung-mass tables) and classifier (spatial) for one vehicle, at 200 Hz and
//! 1 kHz: what a service does once before it says it is ready; `pipeline_*` is both, the
//! classifier's with the observer's pass table (what `replay` does before its first row).
//!
//! Run: `cargo bench -p roadprof-estimator --bench design`. Target (issue 11): ≤ 50 ms at 1 kHz.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use roadprof_estimator::methods::{
    ClassifierDesign, ClassifierMethod, MethodSettings, ObserverDesign, ObserverMethod,
    PipelineDesign,
};
use roadprof_estimator::observe::SolutionStore;
use roadprof_estimator::vehicle::VehicleConfig;

/// The solutions of one design, kept in memory: what a service's file cache gives back, less
/// the file read (about 10 KiB).
#[derive(Default)]
struct Kept(std::sync::Mutex<Option<(u64, Vec<f64>)>>);

impl SolutionStore for Kept {
    fn load(&self, key: u64, len: usize) -> Option<Vec<f64>> {
        let kept = self.0.lock().ok()?;
        kept.as_ref()
            .filter(|(k, v)| *k == key && v.len() == len)
            .map(|(_, v)| v.clone())
    }
    fn save(&self, key: u64, values: &[f64]) {
        if let Ok(mut kept) = self.0.lock() {
            *kept = Some((key, values.to_vec()));
        }
    }
}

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
        // A restart with the Riccati solutions kept from an earlier start (the design cache).
        let kept = Kept::default();
        let store: Option<&dyn SolutionStore> = Some(&kept);
        if let Err(e) =
            ObserverDesign::with_store(ObserverMethod::Kalman, &vehicle, &settings, store)
        {
            panic!("design: {e}");
        }
        group.bench_function(format!("kalman_{rate}hz_kept"), |b| {
            b.iter(|| {
                match ObserverDesign::with_store(
                    ObserverMethod::Kalman,
                    black_box(&vehicle),
                    &settings,
                    store,
                ) {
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
        // What a corner needs before its first sample: both designs, the classifier's with the
        // observer's pass table.
        group.bench_function(format!("pipeline_{rate}hz"), |b| {
            b.iter(|| {
                match PipelineDesign::new(
                    ObserverMethod::Kalman,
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
