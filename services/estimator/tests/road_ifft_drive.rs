//! End to end over the independent road generator: a drive on a `road_ifft` road, simulated with
//! a real damper (friction, asymmetry), classified by the default methods.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use roadprof_estimator::iso8608::IsoClass;
use roadprof_estimator::methods::{self, MethodSettings};
use roadprof_estimator::sim::road_ifft::{RoughDrive, RoughRoad, RoughRoadSpec, Stretch};
use roadprof_estimator::sim::{
    DamperModel, DampingSchedule, DriveSimulator, SimulationOptions, SpeedProfile, collect,
};
use roadprof_estimator::vehicle::{SensorNoise, VehicleConfig};

#[test]
fn class_centre_stretches_with_a_real_damper_are_classified() {
    let mut car = VehicleConfig::preset("sedan").unwrap();
    let stretch = |class: IsoClass| Stretch {
        class,
        length_m: 250.0,
        gd_n0_m3: class.gd_geometric_mean_m3(),
        waviness: 2.0,
    };
    let spec = RoughRoadSpec::new(
        11,
        vec![
            stretch(IsoClass::B),
            stretch(IsoClass::D),
            stretch(IsoClass::C),
            stretch(IsoClass::E),
        ],
    );
    let drive = RoughDrive {
        road: RoughRoad::build(&spec).unwrap(),
        speed: SpeedProfile::constant(12.5).unwrap(),
    };
    let opts = SimulationOptions::noisy(SensorNoise::REALISTIC, 4);
    let damper = DamperModel {
        friction_n: 40.0,
        friction_smoothing_mps: 0.01,
        rebound_factor: 1.4,
        compression_factor: 0.7,
    };
    let sim = DriveSimulator::from_road(
        drive,
        DampingSchedule::constant(car.quarter_car.c_nominal_ns_per_m).unwrap(),
        78.0,
        &car.quarter_car,
        &opts,
    )
    .unwrap()
    .with_damper(damper)
    .unwrap();
    let d = collect(sim, None).unwrap();
    car.noise = SensorNoise::REALISTIC;
    let mut pipe = methods::build_pipeline(
        methods::ObserverMethod::default(),
        methods::ClassifierMethod::default(),
        &car,
        &MethodSettings::default(),
    )
    .unwrap();
    let mut est = Vec::new();
    for s in &d.samples {
        if let Some(e) = pipe.push(&s.m) {
            est.push(e);
        }
    }
    pipe.finish(&mut |e| est.push(e));
    assert_eq!(est.len(), d.samples.len());
    // Score after the first 10 s (start-up) and away from the joins (±25 m = 2 s).
    let (mut scored, mut right) = (0, 0);
    for (s, e) in d.samples.iter().zip(&est) {
        let x = 12.5 * s.m.t_s;
        let near_join = [250.0, 500.0, 750.0].iter().any(|j| (x - j).abs() < 25.0);
        if s.m.t_s < 10.0 || near_join {
            continue;
        }
        scored += 1;
        right += usize::from(e.roughness.class == s.class_true);
        assert!(e.roughness.gd_n0_m3.is_finite());
    }
    let acc = right as f64 / scored as f64;
    assert!(acc > 0.9, "exact accuracy {acc:.3} over {scored} samples");
}
