//! The vehicle service's per-sample work (`WholeCar`: previews, segments, the fused vehicle
//! state, position fixes) allocates nothing once a drive has started: a four-corner drive with
//! 10 Hz fixes and 100 m segments run under a counting global allocator after warm-up, with the
//! segments from the classifier service's states and from the car's own smoothed classifier.
#![allow(clippy::unwrap_used)]

use roadprof_estimator::alloc_count::{CountingAllocator, thread_allocations};
use roadprof_estimator::methods::{ClassifierDesign, ClassifierMethod, MethodSettings};
use roadprof_estimator::vehicle::VehicleConfig;
use roadprof_proto::{Corner, PositionFix, RoadEstimate, RoadState, estimate_flags};
use roadprof_vehicle::WholeCar;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

const DT: f64 = 0.005;
const V: f64 = 15.0;

/// Step `k` of the drive: a fix every 20 samples, an estimate and a state per corner.
fn step(car: &mut WholeCar, k: u64, counts: &mut [u64; 3]) {
    let t = k as f64 * DT;
    let x = V * t;
    if k.is_multiple_of(20) {
        car.on_fix(&PositionFix {
            seq: k / 20,
            t_s: t,
            lat_deg: 45.0 + x / 111_195.0,
            lon_deg: 5.7,
            ..PositionFix::default()
        });
    }
    for corner in Corner::ALL {
        let e = RoadEstimate {
            seq: k,
            t_s: t,
            v_mps: V,
            z_r_hat_m: 0.004 * (x / 1.7).sin() + 0.001 * (x * 2.9).cos(),
            corner: corner as u8,
            flags: estimate_flags::VALID,
            ..RoadEstimate::default()
        };
        let [previews, segments, _] = counts;
        car.on_estimate(corner, &e, &mut |_| *previews += 1, &mut |_| *segments += 1);
    }
    for corner in Corner::ALL {
        // Classes change every 60 m: the segments and the fusion see changes too.
        let gd = if ((x / 60.0) as u64).is_multiple_of(2) {
            2.56e-4
        } else {
            1.024e-3
        };
        let rs = RoadState {
            seq: k,
            t_s: t,
            v_mps: V,
            distance_m: x,
            gd_n0_m3: gd,
            waviness: 2.0,
            class: 2,
            corner: corner as u8,
            flags: estimate_flags::VALID,
            ..RoadState::default()
        };
        let [_, segments, states] = counts;
        car.on_state(corner, &rs, &mut |_| *segments += 1, &mut |_| *states += 1);
    }
}

#[test]
fn the_whole_car_allocates_nothing_per_sample() {
    // Warm-up: the first segment (its IRI lead-in) and the first fixes.
    drive_allocates_nothing(WholeCar::new(2.7, 4, 100.0).unwrap(), 3_000);
}

#[test]
fn the_whole_car_with_smoothed_segments_allocates_nothing_per_sample() {
    let vehicle = VehicleConfig::preset("sedan").unwrap();
    let settings = MethodSettings::default().smoothed();
    let design = ClassifierDesign::new(ClassifierMethod::Spatial, &vehicle, &settings).unwrap();
    let car = WholeCar::new(2.7, 4, 100.0)
        .unwrap()
        .with_segment_classifier(design);
    // Warm-up: the classifier's half minute of look-ahead, then the first segment.
    drive_allocates_nothing(car, 10_000);
}

/// Drives `car` for `warm` steps, then 20 000 more under the counting allocator.
fn drive_allocates_nothing(mut car: WholeCar, warm: u64) {
    let mut counts = [0u64; 3];
    for k in 0..warm {
        step(&mut car, k, &mut counts);
    }
    let before_counts = counts;
    let before = thread_allocations();
    let n = 20_000u64; // 1.5 km more
    for k in warm..warm + n {
        step(&mut car, k, &mut counts);
    }
    let allocations = thread_allocations() - before;
    let [previews, segments, states] = std::array::from_fn(|i| counts[i] - before_counts[i]);
    assert_eq!(
        allocations, 0,
        "{allocations} allocations over {n} steps ({previews} previews, {segments} segments, {states} vehicle states)"
    );
    // The path measured did its work: previews per rear sample, ~15 segments per corner, a
    // state per front-left sample.
    assert_eq!(previews, 2 * n);
    assert!(segments >= 4 * 14, "{segments}");
    assert!(states + 100 >= n, "{states}");
    assert_eq!(car.fixes_dropped, 0);
}
