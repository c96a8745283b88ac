//! The per-sample path allocates nothing: every method's `Pipeline::push` is run under a
//! counting global allocator after warm-up.

use roadprof_estimator::alloc_count::{CountingAllocator, thread_allocations};
use roadprof_estimator::methods::{self, MethodSettings};
use roadprof_estimator::sim::{SimulationOptions, build_scenario, simulate};
use roadprof_estimator::vehicle::{SensorNoise, VehicleConfig};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn pipeline_push_never_allocates() {
    let vehicle = VehicleConfig::preset("sedan").unwrap();
    let spec = build_scenario("speed-step", &vehicle, 5).unwrap();
    let options = SimulationOptions::noisy(SensorNoise::REALISTIC, 5);
    let drive = simulate(&spec, &vehicle.quarter_car, &options, None).unwrap();
    let settings = MethodSettings::default();
    for observer in methods::ObserverMethod::ALL {
        for classifier in methods::ClassifierMethod::ALL {
            let mut pipeline =
                methods::build_pipeline(observer, classifier, &vehicle, &settings).unwrap();
            // Warm-up: the first seconds may fill lazily sized buffers.
            let (warm, rest) = drive.samples.split_at(2000);
            for s in warm {
                pipeline.push(&s.m);
            }
            let before = thread_allocations();
            let mut decided = 0usize;
            for s in rest {
                if let Some(e) = pipeline.push(&s.m) {
                    decided += usize::from(e.roughness.class.is_some());
                }
            }
            let allocations = thread_allocations() - before;
            assert_eq!(
                allocations, 0,
                "{observer}/{classifier} allocated per sample"
            );
            assert!(
                decided > rest.len() / 2,
                "{observer}/{classifier} decided {decided}"
            );
        }
    }
}

#[test]
fn a_wheel_refit_taking_over_allocates_nothing_on_the_per_sample_path() {
    // A tyre 15 % stiffer than calibrated, refits every 60 s: the blocks' hand-over, the wait
    // for the worker and the design swap all happen inside `push`.
    let vehicle = VehicleConfig::preset("sedan").unwrap();
    let mut truth = vehicle.quarter_car.clone();
    truth.k_t_n_per_m *= 1.15;
    let spec = build_scenario("random-iso", &vehicle, 3).unwrap();
    let options = SimulationOptions::noisy(SensorNoise::REALISTIC, 1003);
    let drive = simulate(&spec, &truth, &options, None).unwrap();
    let mut settings = MethodSettings::default();
    settings.observer.kalman.wheel_refit.window_s = 60.0;
    settings.observer.kalman.wheel_refit.apply_after_s = 1.0;
    let mut pipeline = methods::build_pipeline(
        methods::ObserverMethod::Kalman,
        methods::ClassifierMethod::Spatial,
        &vehicle,
        &settings,
    )
    .unwrap();
    let (warm, rest) = drive.samples.split_at(2000);
    for s in warm {
        pipeline.push(&s.m);
    }
    let before = thread_allocations();
    for s in rest {
        pipeline.push(&s.m);
    }
    let allocations = thread_allocations() - before;
    let health = pipeline.observer().health();
    assert!(health.wheel_refits >= 1, "{health:?}");
    assert_eq!(allocations, 0, "allocated per sample around {health:?}");
}
