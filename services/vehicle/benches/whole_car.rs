//! Cost of the vehicle service's work per sample of all four corners (`WholeCar`: previews,
//! segments, the fused vehicle state; no IPC), with the segments from the classifier service's
//! states (`live`) and from the car's own smoothed classifier per corner (`smoothed`, the
//! default).
//!
//! Run: `cargo bench -p roadprof-vehicle --bench whole_car`. One iteration is one sample time:
//! an estimate and a state of each of the four corners.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use roadprof_estimator::IsoClass;
use roadprof_estimator::methods::{ClassifierDesign, ClassifierMethod, MethodSettings};
use roadprof_estimator::sim::{RoadPiece, RoadSpec};
use roadprof_estimator::vehicle::VehicleConfig;
use roadprof_proto::{Corner, RoadEstimate, RoadState, estimate_flags};
use roadprof_vehicle::WholeCar;

const V_MPS: f64 = 12.0;
const WHEELBASE_M: f64 = 2.7;

fn bench_whole_car(c: &mut Criterion) {
    let vehicle = match VehicleConfig::preset("sedan") {
        Ok(v) => v,
        Err(e) => panic!("preset: {e}"),
    };
    let dt = 1.0 / vehicle.sample_rate_hz;
    // A class C road long enough for the bench's laps (the odometer wraps around it).
    let road = match RoadSpec::new(3, vec![RoadPiece::iso(IsoClass::C, 2000.0)]).build() {
        Ok(r) => r,
        Err(e) => panic!("road: {e}"),
    };
    let settings = MethodSettings::default().smoothed();
    for smoothed in [false, true] {
        let mut car = match WholeCar::new(WHEELBASE_M, 4, 100.0) {
            Ok(c) => c,
            Err(e) => panic!("car: {e}"),
        };
        if smoothed {
            match ClassifierDesign::new(ClassifierMethod::Spatial, &vehicle, &settings) {
                Ok(d) => car = car.with_segment_classifier(d),
                Err(e) => panic!("design: {e}"),
            }
        }
        let mut k = 0u64;
        let mut step = |car: &mut WholeCar| {
            let t = k as f64 * dt;
            let x = V_MPS * t;
            for corner in Corner::ALL {
                let behind = if corner.is_rear() { WHEELBASE_M } else { 0.0 };
                let e = RoadEstimate {
                    seq: k,
                    t_s: t,
                    v_mps: V_MPS,
                    z_r_hat_m: road.height_at((x - behind).rem_euclid(1990.0)),
                    corner: corner as u8,
                    flags: estimate_flags::VALID,
                    ..RoadEstimate::default()
                };
                car.on_estimate(
                    corner,
                    &e,
                    &mut |p| {
                        black_box(p);
                    },
                    &mut |s| {
                        black_box(s);
                    },
                );
                let rs = RoadState {
                    seq: k,
                    t_s: t,
                    v_mps: V_MPS,
                    distance_m: x,
                    gd_n0_m3: 2.56e-4,
                    waviness: 2.0,
                    class: 2,
                    corner: corner as u8,
                    flags: estimate_flags::VALID,
                    ..RoadState::default()
                };
                car.on_state(
                    corner,
                    &rs,
                    &mut |s| {
                        black_box(s);
                    },
                    &mut |v| {
                        black_box(v);
                    },
                );
            }
            k += 1;
        };
        // Past the smoothed classifier's half minute and the first segments.
        for _ in 0..10_000 {
            step(&mut car);
        }
        let name = if smoothed { "smoothed" } else { "live" };
        c.bench_function(&format!("whole_car_four_corners_{name}_segments"), |b| {
            b.iter(|| step(black_box(&mut car)))
        });
    }
}

criterion_group!(benches, bench_whole_car);
criterion_main!(benches);
