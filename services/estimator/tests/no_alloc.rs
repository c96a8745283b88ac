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
