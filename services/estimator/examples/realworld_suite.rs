//! Real-world robustness suite (issue 8): cars that differ from their calibration, on roads from
//! an independent generator ([`roadprof_estimator::sim::road_ifft`]), scored per condition.
//!
//! ```text
//! cargo run --release -p roadprof-estimator --example realworld_suite -- \
//!     [--quick] [--seeds N] [--cars sedan,suv,compact,inove] [--conditions urban,highway,...]
//!     [--duration S] [--jobs N] [--out DIR] [--calibration self|truth] [--first-seed N]
//!     [--calibration-s S (length of each calibration drive, default 150)]
//!     [--prior-sd SD] [--band-lo C_PER_M] [--spatial KEY=VALUE (a spatial classifier setting)]
//!     [--kalman KEY=VALUE (a Kalman observer setting; nested ones by their dotted path)]
//!     [--by-distance] [--by-change] [--true-road] [--smooth (decided as a replay can)]
//!     [--segment-rows FILE (every scored segment as CSV)]
//! ```
//!
//! Prints the table and writes it as `DIR/realworld_suite.md` and `DIR/realworld_suite.json`
//! (default `out/realworld-suite`). The full run is 28 conditions × 4 cars × 5 seeds of 300 s
//! (560 drives + 20 calibration drives, about 90 s on 2 cores); `--quick` is 2 seeds of 150 s.
//!
//! # What is simulated
//! - Roads: stretches of ISO classes A–E, Gd(n0) at the class's geometric mean or log-uniform
//!   inside it, waviness w per stretch (or two slopes, one below and one above n0), the
//!   spectrum ending at ISO's 2.83 cycles/m or going on to shorter waves, smooth joins; potholes
//!   (2–6 cm deep, 0.3–1 m long), speed bumps, expansion joints at known places (the class truth
//!   around them is the stretch's).
//! - Cars: the truth car differs from the car that was calibrated: payload (sprung mass),
//!   tyre stiffness, damper friction (Coulomb, smoothed) and rebound/compression asymmetry. The
//!   damper-force channel is the actual force (friction included): it stays the input.
//! - Each car (preset) is calibrated from its own simulated calibration drive (an ordinary
//!   drive on an unknown road, at its calibration load) through [`calibrate`], the single
//!   identification entry point; the estimator never sees the truth car.
//! - Every drive runs through the default methods, built as the CLI builds them
//!   ([`methods::build_pipeline`] with default settings), with realistic sensor noise.
//!
//! # Scores per condition (pooled over cars and seeds)
//! Exact and ±1-class accuracy ([`metrics::evaluate`], time-based, scored = moving samples on an
//! ISO road), the median and 90th percentile of |log4(Ĝd/Gd)| over decided samples (Ĝd the
//! estimate's `gd_n0_m3`, Gd the stretch's true Gd(n0); 1 = one class), and the waviness error
//! once the estimate carries one. Beside them, the information ceiling of the exact accuracy
//! ([`roadprof_estimator::ceiling`]): what an estimator reading the true road, told where every
//! stretch starts and ends, could be expected to reach live and from whole stretches.
//!
//! Conditions that share a geometry (urban, highway, mixed) and a seed share the same class
//! sequence, stretch lengths, realisation phases, speed profile and damping schedule, so the
//! cost of each one-at-a-time condition against `centre` can be read directly.

use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use roadprof_estimator::ceiling::{StretchView, right_class_ceiling};
use roadprof_estimator::classify::{RoadSegment, Segmenter, SpatialClassifierSettings};
use roadprof_estimator::drive::{Drive, DriveSample};
use roadprof_estimator::identify::{SelfCalibSettings, identify_quarter_car, self_calibrate};
use roadprof_estimator::iso8608::{DEFAULT_BAND_CYCLES_PER_M, IsoClass, class_coordinate};
use roadprof_estimator::methods::{self, MethodSettings};
use roadprof_estimator::metrics::{EvaluationOptions, ScoredSample, evaluate};
use roadprof_estimator::observe::SensorAlignment;
use roadprof_estimator::pipeline::{AlignedRoad, ClassifierStage, Estimate, RoadOutput};
use roadprof_estimator::sim::road_ifft::{
    EventKind, Hills, Patchiness, RoadEvent, RoughDrive, RoughRoad, RoughRoadSpec, Stretch,
    class_band_m3, random_speed_profile,
};
use roadprof_estimator::sim::{
    DamperModel, DampingSchedule, DriveSimulator, KMH_TO_MPS, Rng, SimulationOptions, collect,
};
use roadprof_estimator::vehicle::{PRESET_NAMES, QuarterCarParams, SensorNoise, VehicleConfig};

/// How the cars are calibrated today; printed with every table.
// Switch at merge: when `calibrate` uses the self-calibration (no truth), change this label.
const CALIBRATION_LABEL: &str =
    "self-calibrated from the sensor columns of its own calibration drive (no truth)";
/// Label of `--calibration truth` (the truth-based fit, for comparison only).
const TRUTH_CALIBRATION_LABEL: &str = "calibrated with the road truth (comparison run)";
/// Standard gravity, m/s² (friction is set as a fraction of the sprung weight).
const G_MPS2: f64 = 9.806_65;
/// Driven road beyond the drive's distance, m.
const ROAD_MARGIN_M: f64 = 20.0;

type Res<T> = std::result::Result<T, String>;

/// The single identification entry point of the suite: a vehicle file from a calibration drive.
///
/// `self_calib::self_calibrate`, as `roadprof identify` does: the sensor columns only, never the
/// drive's `z_r_true`. `road_scale` is the rig's geometry (1:5 for inove), a given of the test
/// set-up, not something identified.
///
/// Also returns the self-calibration's stated relative standard errors of m_us and k_t, %
/// (`None` for the truth-based fit).
fn calibrate(
    cal: &Drive,
    road_scale: f64,
    name: &str,
    with_truth: bool,
    self_calib: &SelfCalibSettings,
) -> Res<(VehicleConfig, Option<(f64, f64)>)> {
    let (params, noise, sensors, stated) = if with_truth {
        let id = identify_quarter_car(&cal.samples, cal.sample_rate_hz)
            .map_err(|e| format!("{name}: identification with truth: {e}"))?;
        (id.params, id.noise, SensorAlignment::IDENTITY, None)
    } else {
        let settings = SelfCalibSettings {
            road_scale,
            ..self_calib.clone()
        };
        let id = self_calibrate(&cal.samples, cal.sample_rate_hz, &settings)
            .map_err(|e| format!("{name}: self-calibration: {e}"))?;
        let stated = (100.0 * id.m_us.rel_std_err(), 100.0 * id.k_t.rel_std_err());
        (id.params, id.noise, id.sensors, Some(stated))
    };
    let v = VehicleConfig {
        name: format!("{name} (self-calibrated)"),
        sample_rate_hz: cal.sample_rate_hz,
        road_scale,
        quarter_car: params,
        noise,
        arx: None,
        // The sensors do not tell the geometry; the suite drives corners alone.
        wheelbase_m: 2.7,
        track_m: 1.55,
        sensors,
    };
    v.validate()
        .map_err(|e| format!("{name}: identified vehicle: {e}"))?;
    Ok((v, stated))
}

/// Drive geometry: speeds, stretch lengths, damping.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
enum Geometry {
    /// 20–70 km/h, one stop, 60–200 m stretches, damping switched among the levels.
    Urban,
    /// 80–130 km/h, no stop, 200–600 m stretches, nominal damping.
    Highway,
    /// 10–130 km/h, two stops, 60–400 m stretches, damping switched.
    Mixed,
    /// The calibration drive: 25–90 km/h, one stop, 60–200 m stretches, damping switched.
    Calibration,
    /// Residential streets and traffic: 5–30 km/h, three stops, 40–150 m stretches, damping
    /// switched.
    Slow,
}

impl Geometry {
    fn salt(self) -> u64 {
        match self {
            Geometry::Urban => 1,
            Geometry::Highway => 2,
            Geometry::Mixed => 3,
            Geometry::Calibration => 4,
            Geometry::Slow => 5,
        }
    }
    /// (speed range km/h, max accel m/s², stops, stretch lengths m, switched damping).
    fn params(self) -> ((f64, f64), f64, usize, (f64, f64), bool) {
        match self {
            Geometry::Urban => ((20.0, 70.0), 2.0, 1, (60.0, 200.0), true),
            Geometry::Highway => ((80.0, 130.0), 1.0, 0, (200.0, 600.0), false),
            Geometry::Mixed => ((10.0, 130.0), 2.0, 2, (60.0, 400.0), true),
            Geometry::Calibration => ((25.0, 90.0), 2.0, 1, (60.0, 200.0), true),
            Geometry::Slow => ((5.0, 30.0), 1.5, 3, (40.0, 150.0), true),
        }
    }
    /// The vertical alignment's (tangent lengths m, vertical curve m per % of grade change),
    /// as roads are designed for these speeds.
    fn alignment(self) -> ((f64, f64), f64) {
        match self {
            Geometry::Urban | Geometry::Calibration | Geometry::Slow => ((100.0, 400.0), 12.0),
            Geometry::Highway => ((400.0, 1500.0), 80.0),
            Geometry::Mixed => ((150.0, 800.0), 30.0),
        }
    }
}

/// One condition of the suite.
#[derive(Debug, Clone, Copy, Serialize)]
struct Condition {
    name: &'static str,
    what: &'static str,
    geometry: Geometry,
    /// Gd(n0) log-uniform inside the class (else the geometric mean).
    in_class_gd: bool,
    /// Waviness range per stretch.
    waviness: (f64, f64),
    /// Sprung-mass change vs calibration, fraction (range drawn per drive).
    payload: (f64, f64),
    /// Tyre-stiffness change vs calibration, fraction.
    k_t: (f64, f64),
    /// Damper friction and asymmetry.
    friction: bool,
    /// Potholes per km (driven, full-size).
    potholes_per_km: f64,
    /// Speed bumps and expansion joints.
    bumps_joints: bool,
    /// Top of the random road's band, cycles/m (ISO 8608's 2.83, or above it: a measured
    /// profile holds shorter waves too).
    road_top_cycles_per_m: f64,
    /// Waviness below n0 when the spectrum has two slopes (the per-stretch w holds above n0).
    waviness_below_n0: Option<f64>,
    /// Local power wandering about each stretch's level (ln-power sd, correlation length m).
    patchiness: Option<(f64, f64)>,
    /// The car's channels read with constant offsets ([`sensor_offsets`]) and the payload's
    /// sag on the deflection, as a real corner's sensors do.
    sensor_offsets: bool,
    /// Fixed spectral amplitudes with random phases (harmonic superposition) instead of
    /// Gaussian ones.
    random_phase_only: bool,
    /// Hills: the road's largest grade (fraction), on the geometry's vertical alignment
    /// ([`Geometry::alignment`]); `None` = a level road.
    hills: Option<f64>,
    /// The issue's target for exact accuracy, %.
    target_exact_pct: Option<f64>,
}

const BASE: Condition = Condition {
    name: "",
    what: "",
    geometry: Geometry::Urban,
    in_class_gd: false,
    waviness: (2.0, 2.0),
    payload: (0.0, 0.0),
    k_t: (0.0, 0.0),
    friction: false,
    potholes_per_km: 0.0,
    bumps_joints: false,
    road_top_cycles_per_m: DEFAULT_BAND_CYCLES_PER_M.1,
    waviness_below_n0: None,
    patchiness: None,
    sensor_offsets: false,
    hills: None,
    random_phase_only: false,
    target_exact_pct: None,
};

/// The issue's urban drives, which `offsets`, `urban-patchy`, `urban-harmonic`, `hills` and `slow`
/// vary.
const URBAN: Condition = Condition {
    name: "urban",
    what: "urban: in-class Gd, w 1.8–2.3, +20 % payload, friction, potholes",
    in_class_gd: true,
    waviness: (1.8, 2.3),
    payload: (0.2, 0.2),
    friction: true,
    potholes_per_km: 2.0,
    target_exact_pct: Some(90.0),
    ..BASE
};

/// The issue's highway drives, which `hw-hills` varies.
const HIGHWAY: Condition = Condition {
    name: "highway",
    what: "highway 80–130 km/h: in-class Gd, w 1.8–2.3, potholes, joints; calibration load",
    geometry: Geometry::Highway,
    in_class_gd: true,
    waviness: (1.8, 2.3),
    potholes_per_km: 1.0,
    bumps_joints: true,
    target_exact_pct: Some(94.0),
    ..BASE
};

fn conditions() -> Vec<Condition> {
    vec![
        Condition {
            name: "centre",
            what: "urban, class centres, w = 2, calibration load, linear damper",
            target_exact_pct: Some(98.5),
            ..BASE
        },
        Condition {
            name: "centre-highway",
            what: "highway, class centres, w = 2, calibration load",
            geometry: Geometry::Highway,
            target_exact_pct: Some(98.5),
            ..BASE
        },
        Condition {
            name: "waviness",
            what: "centre + w 1.8–2.3 per stretch",
            waviness: (1.8, 2.3),
            ..BASE
        },
        Condition {
            name: "waviness-1.6",
            what: "centre + w = 1.6 on every stretch (a road network built one way)",
            waviness: (1.6, 1.6),
            ..BASE
        },
        Condition {
            name: "waviness-2.4",
            what: "centre + w = 2.4 on every stretch",
            waviness: (2.4, 2.4),
            ..BASE
        },
        Condition {
            name: "hw-waviness-1.6",
            what: "centre-highway + w = 1.6 on every stretch (a motorway built one way)",
            geometry: Geometry::Highway,
            waviness: (1.6, 1.6),
            ..BASE
        },
        Condition {
            name: "hw-waviness-2.4",
            what: "centre-highway + w = 2.4 on every stretch",
            geometry: Geometry::Highway,
            waviness: (2.4, 2.4),
            ..BASE
        },
        Condition {
            name: "payload",
            what: "centre + sprung mass +20 %",
            payload: (0.2, 0.2),
            ..BASE
        },
        Condition {
            name: "in-class-gd",
            what: "centre + Gd(n0) log-uniform in class",
            in_class_gd: true,
            ..BASE
        },
        Condition {
            name: "short-waves",
            what: "in-class-gd on roads whose spectrum goes on to 5 cycles/m (ISO's band ends at 2.83)",
            in_class_gd: true,
            road_top_cycles_per_m: 5.0,
            ..BASE
        },
        Condition {
            name: "two-slope",
            what: "centre with a measured road's shape: w = 2.5 below n0, 1.7 above (Gd(n0) at the break)",
            waviness: (1.7, 1.7),
            waviness_below_n0: Some(2.5),
            ..BASE
        },
        Condition {
            name: "hw-two-slope",
            what: "centre-highway with w = 2.5 below n0, 1.7 above",
            geometry: Geometry::Highway,
            waviness: (1.7, 1.7),
            waviness_below_n0: Some(2.5),
            ..BASE
        },
        Condition {
            name: "patchy",
            what: "centre with a measured road's wandering roughness: local power log-normal about the stretch's level (sd 0.5 in ln power, correlated over 10 m)",
            patchiness: Some((0.5, 10.0)),
            ..BASE
        },
        Condition {
            name: "hw-patchy",
            what: "centre-highway with the same wandering roughness",
            geometry: Geometry::Highway,
            patchiness: Some((0.5, 10.0)),
            ..BASE
        },
        Condition {
            name: "offsets",
            what: "urban read through offset sensors: ride-height zero ±2 cm and the payload's sag, accelerometer biases ±0.2 m/s², load-cell bias ±1 % of the body's weight",
            sensor_offsets: true,
            ..URBAN
        },
        Condition {
            name: "potholes",
            what: "centre + potholes (2–6 cm, 0.3–1 m), ~2 per km",
            potholes_per_km: 2.0,
            ..BASE
        },
        Condition {
            name: "k_t+15",
            what: "centre + tyre stiffness +15 %",
            k_t: (0.15, 0.15),
            ..BASE
        },
        Condition {
            name: "k_t-15",
            what: "centre + tyre stiffness −15 %",
            k_t: (-0.15, -0.15),
            ..BASE
        },
        Condition {
            name: "friction",
            what: "centre + damper friction 0.5–1.5 % of sprung weight, rebound/compression asymmetry",
            friction: true,
            ..BASE
        },
        URBAN,
        Condition {
            name: "urban-patchy",
            what: "urban with the wandering roughness of `patchy` on every stretch",
            patchiness: Some((0.5, 10.0)),
            target_exact_pct: None,
            ..URBAN
        },
        Condition {
            name: "harmonic",
            what: "in-class-gd on roads of fixed amplitudes and random phases (harmonic superposition, as many road simulators make them)",
            in_class_gd: true,
            random_phase_only: true,
            ..BASE
        },
        Condition {
            name: "urban-harmonic",
            what: "urban on roads of fixed amplitudes and random phases",
            random_phase_only: true,
            target_exact_pct: None,
            ..URBAN
        },
        Condition {
            name: "hills",
            what: "urban on a hilly road: grades up to ±8 % joined by 12 m/% vertical curves",
            hills: Some(0.08),
            target_exact_pct: None,
            ..URBAN
        },
        HIGHWAY,
        Condition {
            name: "hw-hills",
            what: "highway on a hilly road: grades up to ±5 % joined by 80 m/% vertical curves",
            hills: Some(0.05),
            target_exact_pct: None,
            ..HIGHWAY
        },
        Condition {
            name: "slow",
            what: "urban at 5–30 km/h with 3 stops and speed bumps (residential streets, traffic)",
            geometry: Geometry::Slow,
            bumps_joints: true,
            target_exact_pct: None,
            ..URBAN
        },
        Condition {
            name: "anything",
            what: "10–130 km/h, 2 stops: in-class Gd, w 1.5–2.5, payload −10…+35 %, k_t ±15 %, friction, potholes, bumps, joints",
            geometry: Geometry::Mixed,
            in_class_gd: true,
            waviness: (1.5, 2.5),
            payload: (-0.1, 0.35),
            k_t: (-0.15, 0.15),
            friction: true,
            potholes_per_km: 2.0,
            bumps_joints: true,
            ..BASE
        },
    ]
}

/// Random damping levels held 10–30 s each, never the same level twice in a row.
fn switched_damping(rng: &mut Rng, levels: &[f64], duration_s: f64) -> Res<DampingSchedule> {
    let n = levels.len() as u64;
    let mut idx = rng.below(n);
    let mut out = vec![(0.0, levels[idx as usize])];
    let mut t = 0.0;
    loop {
        t += rng.uniform_range(10.0, 30.0);
        if t >= duration_s {
            break;
        }
        if n > 1 {
            idx = (idx + 1 + rng.below(n - 1)) % n;
        }
        out.push((t, levels[idx as usize]));
    }
    DampingSchedule::new(out).map_err(|e| e.to_string())
}

/// Events along `length_full_m` (full-size): potholes at `per_km`, plus bumps and joints.
fn place_events(
    rng: &mut Rng,
    length_full_m: f64,
    potholes_per_km: f64,
    bumps_joints: bool,
    geometry: Geometry,
) -> Vec<RoadEvent> {
    let km = length_full_m / 1000.0;
    let mut want: Vec<EventKind> = Vec::new();
    let n_potholes = (potholes_per_km * km).round() as usize;
    want.extend(std::iter::repeat_n(EventKind::Pothole, n_potholes));
    if bumps_joints {
        // Speed bumps only where the geometry has slow streets; joints on fast roads.
        let (bumps, joints) = match geometry {
            Geometry::Urban | Geometry::Calibration | Geometry::Slow => {
                ((1.0 * km).round() as usize, 0)
            }
            Geometry::Highway => (0, (1.0 * km).round() as usize),
            Geometry::Mixed => ((0.5 * km).round() as usize, (0.5 * km).round() as usize),
        };
        want.extend(std::iter::repeat_n(EventKind::SpeedBump, bumps));
        want.extend(std::iter::repeat_n(EventKind::ExpansionJoint, joints));
    }
    // Evenly spread slots with jitter: never overlapping, never at the road's ends.
    let n = want.len();
    let mut out = Vec::with_capacity(n);
    for (i, kind) in want.into_iter().enumerate() {
        let slot = length_full_m / (n as f64 + 1.0);
        let start = slot * (i as f64 + 1.0) + rng.uniform_range(-0.3, 0.3) * slot;
        let (length_m, height_m) = match kind {
            EventKind::Pothole => (rng.uniform_range(0.3, 1.0), -rng.uniform_range(0.02, 0.06)),
            EventKind::SpeedBump => (rng.uniform_range(2.0, 4.0), rng.uniform_range(0.05, 0.08)),
            EventKind::ExpansionJoint => (
                rng.uniform_range(0.03, 0.08),
                -rng.uniform_range(0.01, 0.02),
            ),
        };
        out.push(RoadEvent {
            kind,
            start_m: start,
            length_m,
            height_m,
        });
    }
    // Bumps, potholes and joints were drawn by kind; shuffle their places so that kinds mix.
    for i in (1..out.len()).rev() {
        let j = rng.below(i as u64 + 1) as usize;
        let (a, b) = (out[i].start_m, out[j].start_m);
        out[i].start_m = b;
        out[j].start_m = a;
    }
    out
}

/// Everything one simulated drive needs, drawn from the seed.
struct DrivePlan {
    drive: RoughDrive,
    damping: DampingSchedule,
    truth: QuarterCarParams,
    damper: Option<DamperModel>,
    duration_s: f64,
    /// Constant offsets on z_def, z̈_s, z̈_us and F (m, m/s², m/s², N), if the sensors have any.
    offsets: Option<[f64; 4]>,
}

/// The constant offsets of the sensors of `car` for `seed` (the same on its calibration drive
/// and on every drive of the seed): the ride-height sensor's zero ±2 cm (rig-scaled), both
/// accelerometers' biases ±0.2 m/s², the load cell's ±1 % of the body's weight.
fn sensor_offsets(car: &VehicleConfig, seed: u64) -> [f64; 4] {
    let mut r = Rng::stream(seed.wrapping_mul(0x100), 9);
    let weight = car.quarter_car.m_s_kg * G_MPS2;
    [
        r.uniform_range(-0.02, 0.02) * car.road_scale,
        r.uniform_range(-0.2, 0.2),
        r.uniform_range(-0.2, 0.2),
        r.uniform_range(-0.01, 0.01) * weight,
    ]
}

/// How the channels of every car of `seed` are installed (`--installed`; the same on its
/// calibration drive and on every drive of the seed): each of z̈_s, z̈_us and F −1…+2 samples
/// late against z_def, the deflection read on a linkage of ratio 0.6–0.9 and the force at a
/// damper of ratio 0.6–0.9 (which the masses absorb); each accelerometer mounted upside down,
/// the deflection sensor and the load cell the other way round, each one time in four (so
/// some seeds have two reversed, which the self-calibration reads as a third). Returns what the
/// self-calibration should find, and the force's scale.
fn installation(seed: u64) -> (SensorAlignment, f64) {
    let mut r = Rng::stream(seed.wrapping_mul(0x100), 10);
    let mut lag = || r.below(4) as i32 - 1;
    let (body, wheel, force) = (lag(), lag(), lag());
    let deflection_scale = r.uniform_range(0.6, 0.9);
    let force_scale = 1.0 / r.uniform_range(0.6, 0.9);
    let mut sign = || if r.below(4) == 0 { -1 } else { 1 };
    let (body_sign, wheel_sign, deflection_sign, force_sign) = (sign(), sign(), sign(), sign());
    let found = SensorAlignment {
        deflection_scale: f64::from(deflection_sign) * deflection_scale,
        zdd_s_sign: body_sign,
        zdd_us_sign: wheel_sign,
        f_damper_sign: force_sign,
        zdd_s_lag_samples: body,
        zdd_us_lag_samples: wheel,
        f_damper_lag_samples: force,
    };
    (found, force_scale)
}

/// `drive` read through the installation of `seed` ([`installation`]).
fn installed(drive: Drive, seed: u64) -> Drive {
    let (found, force_scale) = installation(seed);
    // Reading through an installation undoes its correction: each channel taken that many rows
    // earlier, the deflection times the ratio.
    let install = SensorAlignment {
        deflection_scale: 1.0 / found.deflection_scale,
        zdd_s_sign: found.zdd_s_sign,
        zdd_us_sign: found.zdd_us_sign,
        f_damper_sign: found.f_damper_sign,
        zdd_s_lag_samples: -found.zdd_s_lag_samples,
        zdd_us_lag_samples: -found.zdd_us_lag_samples,
        f_damper_lag_samples: -found.f_damper_lag_samples,
    };
    let mut samples = install.applied_to(&drive.samples, drive.sample_rate_hz);
    for s in &mut samples {
        s.m.f_damper_n *= force_scale;
    }
    Drive { samples, ..drive }
}

/// Streams of one drive's random choices, so that conditions differ only where they should.
fn stream(seed: u64, geometry: Geometry, what: u64) -> Rng {
    Rng::stream(seed.wrapping_mul(0x100) ^ geometry.salt(), what)
}

fn plan(
    cond: &Condition,
    car: &VehicleConfig,
    seed: u64,
    duration_s: f64,
    classes: &[IsoClass],
) -> Res<DrivePlan> {
    let g = cond.geometry;
    let ((v_lo, v_hi), accel, stops, (len_lo, len_hi), switched) = g.params();
    let mut r_speed = stream(seed, g, 1);
    let speed = random_speed_profile(
        &mut r_speed,
        duration_s,
        (v_lo * KMH_TO_MPS, v_hi * KMH_TO_MPS),
        accel,
        stops,
    )
    .map_err(|e| e.to_string())?;
    let scale = car.road_scale;
    let total_driven = speed.distance_at(duration_s) + ROAD_MARGIN_M;
    let (mut r_layout, mut r_gd, mut r_w) =
        (stream(seed, g, 2), stream(seed, g, 3), stream(seed, g, 4));
    let mut stretches = Vec::new();
    let mut driven = 0.0;
    let mut prev: Option<IsoClass> = None;
    while driven < total_driven {
        let len = r_layout.uniform_range(len_lo, len_hi);
        let pool: Vec<IsoClass> = classes
            .iter()
            .copied()
            .filter(|c| Some(*c) != prev)
            .collect();
        let class = pool[r_layout.below(pool.len() as u64) as usize];
        prev = Some(class);
        // Draw both always, so that switching a condition on does not move the other draws.
        let (lo, hi) = class_band_m3(class);
        let gd_draw = r_gd.uniform_range(lo.ln(), hi.ln()).exp();
        let w_draw = r_w.uniform_range(cond.waviness.0, cond.waviness.1);
        stretches.push(Stretch {
            class,
            length_m: len / scale,
            gd_n0_m3: if cond.in_class_gd {
                gd_draw
            } else {
                class.gd_geometric_mean_m3()
            },
            waviness: w_draw,
        });
        driven += len;
    }
    let mut spec = RoughRoadSpec::new(stream(seed, g, 5).next_u64(), stretches);
    spec.height_scale = scale;
    spec.length_scale = scale;
    spec.band_cycles_per_m.1 = cond.road_top_cycles_per_m;
    spec.waviness_below_n0 = cond.waviness_below_n0;
    spec.patchiness = cond.patchiness.map(|(sd, len)| Patchiness {
        sd_ln_power: sd,
        length_m: len,
    });
    spec.random_phase_only = cond.random_phase_only;
    spec.hills = cond.hills.map(|max_grade| {
        let (tangent_m, curve_m_per_pct) = g.alignment();
        Hills {
            max_grade,
            tangent_m,
            curve_m_per_pct,
        }
    });
    spec.events = place_events(
        &mut stream(seed, g, 6),
        spec.full_length_m(),
        cond.potholes_per_km,
        cond.bumps_joints,
        g,
    );
    let road = RoughRoad::build(&spec).map_err(|e| e.to_string())?;
    let q = &car.quarter_car;
    let damping = if switched && !q.damping_levels_ns_per_m.is_empty() {
        switched_damping(
            &mut stream(seed, g, 7),
            &q.damping_levels_ns_per_m,
            duration_s,
        )?
    } else {
        DampingSchedule::constant(q.c_nominal_ns_per_m).map_err(|e| e.to_string())?
    };
    let mut r_car = stream(seed, g, 8);
    let payload = r_car.uniform_range(cond.payload.0, cond.payload.1);
    let kt = r_car.uniform_range(cond.k_t.0, cond.k_t.1);
    let friction_frac = r_car.uniform_range(0.005, 0.015);
    let rebound = r_car.uniform_range(1.2, 1.5);
    let compression = r_car.uniform_range(0.6, 0.8);
    let mut truth = q.clone();
    truth.m_s_kg *= 1.0 + payload;
    truth.k_t_n_per_m *= 1.0 + kt;
    let damper = cond.friction.then(|| DamperModel {
        friction_n: friction_frac * q.m_s_kg * G_MPS2,
        // Friction builds up within a few mm/s of stroke speed (scaled with the rig).
        friction_smoothing_mps: 0.01 * scale.sqrt(),
        rebound_factor: rebound,
        compression_factor: compression,
    });
    // The payload sags the suspension by Δm g / k_s: the deflection reads that much less.
    let offsets = cond.sensor_offsets.then(|| {
        let mut o = sensor_offsets(car, seed);
        o[0] -= (truth.m_s_kg - q.m_s_kg) * G_MPS2 / q.k_s_n_per_m;
        o
    });
    Ok(DrivePlan {
        drive: RoughDrive { road, speed },
        damping,
        truth,
        damper,
        duration_s,
        offsets,
    })
}

/// Simulates plan `p` sampled at `sample_rate_hz`.
fn simulate(p: &DrivePlan, noise_seed: u64, sample_rate_hz: f64) -> Res<Drive> {
    let opts = SimulationOptions::noisy_at(sample_rate_hz, SensorNoise::REALISTIC, noise_seed);
    let mut sim = DriveSimulator::from_road(
        p.drive.clone(),
        p.damping.clone(),
        p.duration_s,
        &p.truth,
        &opts,
    )
    .map_err(|e| e.to_string())?;
    if let Some(d) = p.damper {
        sim = sim.with_damper(d).map_err(|e| e.to_string())?;
    }
    let mut drive = collect(sim, None).map_err(|e| e.to_string())?;
    if let Some([z_def, zdd_s, zdd_us, force]) = p.offsets {
        for s in &mut drive.samples {
            s.m.z_def_m += z_def;
            s.m.zdd_s_mps2 += zdd_s;
            s.m.zdd_us_mps2 += zdd_us;
            s.m.f_damper_n += force;
        }
    }
    Ok(drive)
}

/// The calibration drive of `car`: an ordinary drive of `--calibration-s` (default 150 s) at
/// 25–90 km/h with one stop on an unknown road of classes B–D (A–B with
/// `--calibration-smooth`), in-class Gd, w 1.8–2.3 per stretch (or `--calibration-waviness` on
/// every stretch), stationary stretches unless `--calibration-patchiness`, level unless
/// `--calibration-hills`; damping switched, calibration load, linear damper; read through the
/// car's offset sensors if `--calibration-offsets`.
fn calibration_drive(car: &VehicleConfig, seed: u64, args: &Args) -> Res<Drive> {
    let cond = Condition {
        geometry: Geometry::Calibration,
        in_class_gd: true,
        waviness: args.calibration_waviness.map_or((1.8, 2.3), |w| (w, w)),
        patchiness: args.calibration_patchiness,
        sensor_offsets: args.calibration_offsets,
        hills: args.calibration_hills,
        ..BASE
    };
    let p = plan(
        &cond,
        car,
        seed,
        args.calibration_s,
        if args.calibration_smooth {
            &[IsoClass::A, IsoClass::B]
        } else {
            &[IsoClass::B, IsoClass::C, IsoClass::D]
        },
    )?;
    simulate(&p, seed.wrapping_mul(7919) ^ 0xCA1, args.sample_rate_hz)
}

/// Per-drive scores, summed per condition later.
#[derive(Debug, Clone, Default)]
struct Tally {
    drives: usize,
    scored: u64,
    right: u64,
    within_one: u64,
    /// |log4(Ĝd/Gd)| on decided samples.
    gd_err: Vec<f32>,
    /// |ŵ − w| on decided samples (empty until the estimate has a waviness).
    w_err: Vec<f32>,
    event_samples: u64,
    event_right: u64,
    /// Events on the road driven, events of them reported, reports, reports on a true event.
    events_true: u64,
    events_found: u64,
    events_reported: u64,
    events_reported_true: u64,
    /// Road driven, full-size km.
    km: f64,
    /// (scored samples, misclassified) by distance into the stretch: < 2, 5, 10, 25, 50 m, rest.
    diag: [[u64; 2]; 6],
    /// `--by-change`: per step direction of the nearest class change (0 up = rougher after it,
    /// 1 down) and signed distance bin to it ([`CHANGE_BINS`]): (scored, misclassified,
    /// misclassified as the class on the other side of the change).
    by_change: [[[u64; 3]; CHANGE_BINS.len()]; 2],
    /// `--by-change`: (scored, misclassified, estimate below the truth) by speed bin
    /// ([`SPEED_BINS`]), far (> 25 m) from any change.
    by_speed: [[u64; 3]; SPEED_BINS.len()],
    /// `--by-change`: the live ceiling's expected misclassified samples in the same cells.
    by_speed_ceiling_err: [f64; SPEED_BINS.len()],
    /// `--by-change`: (sum of the signed Gd(n0) error in classes, samples) on decided samples,
    /// by speed bin ([`SPEED_BINS`]) and by the stretch's true waviness ([`W_BINS`]).
    bias_by_speed: [(f64, u64); SPEED_BINS.len()],
    bias_by_w: [(f64, u64); W_BINS.len()],
    /// The same by the stretch's true class (A first).
    bias_by_class: [(f64, u64); 8],
    /// Sums over the scored samples of the information ceiling's probability of the right class
    /// ([`Ceiling`]): live (the stretch seen from its start to the look-ahead) and the whole
    /// stretch (a replay that knows where each stretch ends).
    ceiling_live: f64,
    ceiling_whole: f64,
    /// Road segments of [`SEGMENT_M`] full-size m ([`Segmenter`], what a map receives): those
    /// scored, of them in the true class and within one class of it, and |Δ class| of their
    /// Gd(n0) against the segment's true level.
    segments: u64,
    segments_right: u64,
    segments_within_one: u64,
    segment_gd_err: Vec<f32>,
    /// Per scored segment (for `--segment-rows` and [`SharedSegmentErrors`]): (index, true
    /// class coordinate, estimated class coordinate, true class, estimated class), the classes
    /// as indices from A.
    segment_rows: Vec<(u64, f32, f32, u8, u8)>,
}

/// Length of the scored road segments, full-size m (the map's default).
const SEGMENT_M: f64 = 100.0;

/// Upper edges of the true-waviness bins of the signed Gd(n0) error.
const W_BINS: [f64; 5] = [1.85, 1.95, 2.05, 2.15, f64::INFINITY];

/// Upper edges of the signed distance bins to the nearest class change, m (negative = before).
const CHANGE_BINS: [f64; 12] = [
    -25.0,
    -10.0,
    -5.0,
    -2.0,
    0.0,
    2.0,
    5.0,
    10.0,
    25.0,
    50.0,
    100.0,
    f64::INFINITY,
];
/// Upper edges of the speed bins, m/s.
const SPEED_BINS: [f64; 4] = [3.0, 8.0, 14.0, f64::INFINITY];

impl Tally {
    fn add(&mut self, o: &Tally) {
        self.drives += o.drives;
        self.scored += o.scored;
        self.right += o.right;
        self.within_one += o.within_one;
        self.gd_err.extend_from_slice(&o.gd_err);
        self.w_err.extend_from_slice(&o.w_err);
        self.event_samples += o.event_samples;
        self.event_right += o.event_right;
        self.events_true += o.events_true;
        self.events_found += o.events_found;
        self.events_reported += o.events_reported;
        self.events_reported_true += o.events_reported_true;
        self.km += o.km;
        self.ceiling_live += o.ceiling_live;
        self.ceiling_whole += o.ceiling_whole;
        self.segments += o.segments;
        self.segments_right += o.segments_right;
        self.segments_within_one += o.segments_within_one;
        self.segment_gd_err.extend_from_slice(&o.segment_gd_err);
        for i in 0..6 {
            self.diag[i][0] += o.diag[i][0];
            self.diag[i][1] += o.diag[i][1];
        }
        for (a, b) in self.by_change.iter_mut().zip(&o.by_change) {
            for (a, b) in a.iter_mut().zip(b) {
                for (a, b) in a.iter_mut().zip(b) {
                    *a += b;
                }
            }
        }
        for (a, b) in self
            .by_speed_ceiling_err
            .iter_mut()
            .zip(&o.by_speed_ceiling_err)
        {
            *a += b;
        }
        for (a, b) in self.by_speed.iter_mut().zip(&o.by_speed) {
            for (a, b) in a.iter_mut().zip(b) {
                *a += b;
            }
        }
        for (a, b) in self
            .bias_by_speed
            .iter_mut()
            .chain(self.bias_by_w.iter_mut())
            .chain(self.bias_by_class.iter_mut())
            .zip(
                o.bias_by_speed
                    .iter()
                    .chain(&o.bias_by_w)
                    .chain(&o.bias_by_class),
            )
        {
            a.0 += b.0;
            a.1 += b.1;
        }
    }
}

/// `settings` with one field replaced: `kv` is `KEY=VALUE`, the value as JSON.
fn with_setting<T: Serialize + serde::de::DeserializeOwned>(
    settings: &T,
    kv: &str,
    flag: &str,
) -> Res<T> {
    let (k, v) = kv
        .split_once('=')
        .ok_or(format!("{flag}: expected KEY=VALUE"))?;
    let mut j = serde_json::to_value(settings).map_err(|e| e.to_string())?;
    // A nested setting by its dotted path, e.g. sensor_offsets.learn_s.
    let pointer = format!("/{}", k.replace('.', "/"));
    let Some(slot) = j.pointer_mut(&pointer) else {
        return Err(format!("{flag} {kv}: no setting {k}"));
    };
    *slot = serde_json::from_str(v).map_err(|e| format!("{flag} {kv}: {e}"))?;
    serde_json::from_value(j).map_err(|e| format!("{flag} {kv}: {e}"))
}

/// Method settings of the run: the defaults unless `--prior-sd`/`--band-lo` change them.
static METHOD_SETTINGS: std::sync::OnceLock<MethodSettings> = std::sync::OnceLock::new();

fn run_pipeline(vehicle: &VehicleConfig, samples: &[DriveSample]) -> Res<Vec<Estimate>> {
    let defaults = MethodSettings::default();
    let mut pipe = methods::build_pipeline(
        methods::ObserverMethod::default(),
        methods::ClassifierMethod::default(),
        vehicle,
        METHOD_SETTINGS.get().unwrap_or(&defaults),
    )
    .map_err(|e| e.to_string())?;
    let mut est = Vec::with_capacity(samples.len());
    for s in samples {
        if let Some(e) = pipe.push(&s.m) {
            est.push(e);
        }
    }
    pipe.finish(&mut |e| est.push(e));
    one_per_sample("pipeline", est, samples.len())
}

/// `est` when it holds one estimate per sample of a drive of `n`, else why not (`what` gave it).
fn one_per_sample(what: &str, est: Vec<Estimate>, n: usize) -> Res<Vec<Estimate>> {
    if est.len() != n {
        return Err(format!(
            "{what} gave {} estimates for {n} samples",
            est.len()
        ));
    }
    Ok(est)
}

/// The default classifier on the drive's true road (`--true-road`), without the observer and
/// its correction: one estimate per sample, as [`run_pipeline`] gives.
fn classify_true_road(vehicle: &VehicleConfig, samples: &[DriveSample]) -> Res<Vec<Estimate>> {
    let defaults = MethodSettings::default();
    let design = methods::ClassifierDesign::new(
        methods::ClassifierMethod::default(),
        vehicle,
        METHOD_SETTINGS.get().unwrap_or(&defaults),
    )
    .map_err(|e| e.to_string())?;
    let mut stage = ClassifierStage::new(design.classifier());
    let mut est = Vec::with_capacity(samples.len());
    for s in samples {
        let z = s
            .z_r_true_m
            .ok_or("--true-road: a sample without the true road")?;
        let input = AlignedRoad {
            t_s: s.m.t_s,
            v_mps: s.m.v_mps,
            road: RoadOutput {
                z_r_hat_m: z,
                valid: true,
            },
            ..AlignedRoad::default()
        };
        est.extend(stage.push(&input));
    }
    stage.finish(&mut |e| est.push(e));
    one_per_sample("classifier", est, samples.len())
}

/// The information ceiling of each sample's class decision ([`roadprof_estimator::ceiling`]):
/// what any estimator could reach on the true road, told where each stretch starts, in the
/// classifier's band at the sample's speed and with its look-ahead. The stretch's waviness is
/// known to the spread of the condition's per-stretch w (uniform in its range: sd = range/√12;
/// known exactly on a condition of one w).
#[derive(Debug, Clone, Copy)]
struct Ceiling {
    band_cycles_per_m: (f64, f64),
    max_cycles_per_sample: f64,
    min_temporal_hz: f64,
    lookahead_s: f64,
    waviness_sd: f64,
}

impl Ceiling {
    fn new(spatial: &SpatialClassifierSettings, cond: &Condition) -> Ceiling {
        Ceiling {
            band_cycles_per_m: spatial.band_cycles_per_m,
            max_cycles_per_sample: spatial.max_cycles_per_sample,
            min_temporal_hz: spatial.min_temporal(),
            lookahead_s: spatial.lookahead_s,
            waviness_sd: (cond.waviness.1 - cond.waviness.0) / 12f64.sqrt(),
        }
    }

    /// The views of the sample's stretch at full-size speed `v_mps`, `into_m` into a stretch of
    /// `length_m` (full-size m): (live, whole stretch).
    fn views(&self, v_mps: f64, fs_hz: f64, into_m: f64, length_m: f64) -> [StretchView; 2] {
        let v = v_mps.abs();
        let band = (
            self.band_cycles_per_m.0.max(self.min_temporal_hz / v),
            self.band_cycles_per_m
                .1
                .min(self.max_cycles_per_sample * fs_hz / v),
        );
        let view = |seen_m: f64| StretchView {
            seen_m,
            band_cycles_per_m: band,
            waviness_sd: self.waviness_sd,
        };
        [
            view((into_m + self.lookahead_s * v).min(length_m)),
            view(length_m),
        ]
    }
}

fn score(plan: &DrivePlan, drive: &Drive, est: &[Estimate], ceiling: &Ceiling) -> Tally {
    let scored = ScoredSample::pair(&drive.samples, est);
    let ev = evaluate(&scored, None, &EvaluationOptions::default());
    let count = |f: Option<f64>| (f.unwrap_or(0.0) * ev.scored_samples as f64).round() as u64;
    let mut t = Tally {
        drives: 1,
        scored: ev.scored_samples,
        right: count(ev.overall_accuracy),
        within_one: count(ev.within_one_class),
        ..Tally::default()
    };
    // Event reports against the events on the road driven (a report within 3 m of an event's
    // extent, full-size, is on it).
    let road = &plan.drive.road;
    let scale = road.length_scale();
    let driven = drive
        .samples
        .last()
        .map_or(0.0, |s| plan.drive.distance_at(s.m.t_s));
    t.km = driven / scale / 1000.0;
    let on_road: Vec<(f64, f64)> = road
        .events()
        .iter()
        .map(|e| (e.start_m * scale, (e.start_m + e.length_m) * scale))
        .filter(|(a, _)| *a < driven)
        .collect();
    let mut found = vec![false; on_road.len()];
    let margin = 3.0 * scale;
    for ev in est.iter().filter_map(|e| e.roughness.event) {
        let (a, b) = (ev.distance_m - margin, ev.distance_m + ev.length_m + margin);
        let mut on_event = false;
        for (hit, (s0, s1)) in found.iter_mut().zip(&on_road) {
            if *s0 <= b && a <= *s1 {
                *hit = true;
                on_event = true;
            }
        }
        t.events_reported += 1;
        t.events_reported_true += u64::from(on_event);
    }
    t.events_true = on_road.len() as u64;
    t.events_found = found.iter().filter(|f| **f).count() as u64;
    score_segments(plan, drive, est, &mut t);
    // Class changes along the drive: (distance, class before, class after).
    let mut changes: Vec<(f64, IsoClass, IsoClass)> = Vec::new();
    let mut last: Option<IsoClass> = None;
    for s in &drive.samples {
        let Some(c) = s.class_true else { continue };
        if let Some(p) = last
            && p != c
        {
            changes.push((plan.drive.distance_at(s.m.t_s), p, c));
        }
        last = Some(c);
    }
    let driven_full = driven / scale;
    let mut prev_st: Option<*const roadprof_estimator::sim::road_ifft::Stretch> = None;
    let mut x_change = 0.0;
    for (s, e) in drive.samples.iter().zip(est) {
        let Some(truth) = s.class_true else { continue };
        let x = plan.drive.distance_at(s.m.t_s);
        let mut p_live = 0.0;
        if let Some((st, start)) = road.stretch_and_start_at(x) {
            // The last stretch is cut where the drive ends.
            let length = st.length_m.min(driven_full - start);
            let [live, whole] = ceiling.views(
                s.m.v_mps / scale,
                drive.sample_rate_hz,
                x / scale - start,
                length,
            );
            p_live = right_class_ceiling(st.gd_n0_m3, &live);
            t.ceiling_live += p_live;
            t.ceiling_whole += right_class_ceiling(st.gd_n0_m3, &whole);
        }
        if !changes.is_empty() && (s.m.v_mps.abs() >= 1.0) {
            let i = changes.partition_point(|c| c.0 <= x);
            let near = [i.checked_sub(1), (i < changes.len()).then_some(i)]
                .into_iter()
                .flatten()
                .min_by(|&a, &b| {
                    (changes[a].0 - x)
                        .abs()
                        .total_cmp(&(changes[b].0 - x).abs())
                });
            if let Some(k) = near {
                let (xc, before, after) = changes[k];
                let d = x - xc;
                let dir = usize::from(after < before);
                let bin = CHANGE_BINS.iter().position(|&b| d < b).unwrap_or(0);
                let other = if d < 0.0 { after } else { before };
                let cell = &mut t.by_change[dir][bin];
                cell[0] += 1;
                cell[1] += u64::from(e.roughness.class != Some(truth));
                cell[2] += u64::from(e.roughness.class == Some(other));
                if d.abs() > 25.0 {
                    let sb = SPEED_BINS
                        .iter()
                        .position(|&b| s.m.v_mps.abs() < b)
                        .unwrap_or(0);
                    t.by_speed_ceiling_err[sb] += 1.0 - p_live;
                    let c = &mut t.by_speed[sb];
                    c[0] += 1;
                    c[1] += u64::from(e.roughness.class != Some(truth));
                    c[2] += u64::from(e.roughness.class.is_some_and(|c| c < truth));
                }
            }
        }
        if let Some(st) = plan.drive.road.stretch_at(x) {
            let p = st as *const _;
            if prev_st != Some(p) {
                prev_st = Some(p);
                x_change = x;
            }
            let d = x - x_change;
            let bin = [2.0, 5.0, 10.0, 25.0, 50.0, f64::INFINITY]
                .iter()
                .position(|&b| d < b)
                .unwrap_or(5);
            t.diag[bin][0] += 1;
            t.diag[bin][1] += u64::from(e.roughness.class != Some(truth));
        }
        if plan.drive.road.event_at(x).is_some() {
            t.event_samples += 1;
            t.event_right += u64::from(e.roughness.class == Some(truth));
        }
        let g_hat = e.roughness.gd_n0_m3;
        if let (Some(_), Some(st)) = (e.roughness.class, plan.drive.road.stretch_at(x))
            && g_hat > 0.0
            && g_hat.is_finite()
        {
            let signed = class_coordinate(g_hat) - class_coordinate(st.gd_n0_m3);
            t.gd_err.push(signed.abs() as f32);
            let sb = SPEED_BINS
                .iter()
                .position(|&b| s.m.v_mps.abs() < b)
                .unwrap_or(0);
            let wb = W_BINS.iter().position(|&b| st.waviness < b).unwrap_or(0);
            let cb = (IsoClass::ALL
                .iter()
                .position(|c| *c == st.class)
                .unwrap_or(0))
            .min(7);
            for cell in [
                &mut t.bias_by_speed[sb],
                &mut t.bias_by_w[wb],
                &mut t.bias_by_class[cb],
            ] {
                cell.0 += signed;
                cell.1 += 1;
            }
            let w_hat = e.roughness.waviness;
            if w_hat > 0.0 && w_hat.is_finite() {
                t.w_err.push((w_hat - st.waviness).abs() as f32);
            }
        }
    }
    t
}

/// Scores the road segments a map would receive from `est` ([`Segmenter`], [`SEGMENT_M`]): a
/// segment's truth is the class holding most of its length and the length-weighted mean class
/// coordinate of its stretches, both on the segmenter's own odometer.
fn score_segments(plan: &DrivePlan, drive: &Drive, est: &[Estimate], t: &mut Tally) {
    let road = &plan.drive.road;
    let length_m = SEGMENT_M * road.length_scale();
    let Ok(mut segmenter) = Segmenter::new(length_m) else {
        return;
    };
    let mut segments: Vec<RoadSegment> = Vec::new();
    // Per segment index, on the segmenter's own odometer: length on each true class, and the
    // length-weighted true coordinate.
    let mut truth: Vec<([f64; 8], f64, f64)> = Vec::new();
    for (s, e) in drive.samples.iter().zip(est) {
        let x_prev = segmenter.distance_m();
        segmenter.push(e, &mut |seg| segments.push(seg));
        let x = segmenter.distance_m();
        let dx = x - x_prev;
        let (Some(class), Some(st)) = (
            s.class_true,
            road.stretch_at(plan.drive.distance_at(s.m.t_s)),
        ) else {
            continue;
        };
        let k = (x / length_m).floor() as usize;
        if truth.len() <= k {
            truth.resize(k + 1, ([0.0; 8], 0.0, 0.0));
        }
        let cell = &mut truth[k];
        cell.0[class.index()] += dx;
        cell.1 += dx * class_coordinate(st.gd_n0_m3);
        cell.2 += dx;
    }
    segmenter.finish(&mut |seg| segments.push(seg));
    for seg in &segments {
        let Some((lengths, coordinate_sum, covered)) = truth.get(seg.index as usize) else {
            continue;
        };
        // Segments the road truth covers for at least half of their length are scored.
        if *covered < 0.5 * (seg.end_m - seg.start_m) {
            continue;
        }
        let true_class = (0..8)
            .max_by(|&a, &b| lengths[a].total_cmp(&lengths[b]))
            .and_then(IsoClass::from_index);
        let (Some(true_class), Some(class)) = (true_class, seg.class) else {
            continue;
        };
        t.segments += 1;
        t.segments_right += u64::from(class == true_class);
        t.segments_within_one += u64::from(class.index().abs_diff(true_class.index()) <= 1);
        if seg.gd_n0_m3.is_finite() && seg.gd_n0_m3 > 0.0 {
            let (estimated, true_level) =
                (class_coordinate(seg.gd_n0_m3), coordinate_sum / covered);
            t.segment_gd_err.push((estimated - true_level).abs() as f32);
            t.segment_rows.push((
                seg.index,
                true_level as f32,
                estimated as f32,
                true_class.index() as u8,
                class.index() as u8,
            ));
        }
    }
}

/// Where a run's calibrations and drives sit in its lists: drives are conditions × cars ×
/// seeds, seeds fastest; calibrations the cars × seeds of one condition.
#[derive(Debug, Clone, Copy)]
struct DriveOrder {
    cars: usize,
    seeds: usize,
}

impl DriveOrder {
    fn new(cars: usize, seeds: usize) -> DriveOrder {
        DriveOrder { cars, seeds }
    }

    /// How many calibrations (cars × seeds).
    fn calibrations(self) -> usize {
        self.cars * self.seeds
    }

    /// Index of the drive of condition `ci`, car `k` and seed `si` (with `ci` 0, of the
    /// calibration of car `k` and seed `si`).
    fn index(self, ci: usize, k: usize, si: usize) -> usize {
        (ci * self.cars + k) * self.seeds + si
    }

    /// (condition, car, seed) of drive `i` (of calibration `i`: condition 0).
    fn parts(self, i: usize) -> (usize, usize, usize) {
        let n = self.calibrations().max(1);
        let rest = i % n;
        (i / n, rest / self.seeds.max(1), rest % self.seeds.max(1))
    }
}

/// Writes every scored segment of `tallies` (in the drives' order: condition × car × seed) to
/// `path` as CSV.
fn write_segment_rows(
    path: &std::path::Path,
    tallies: &[Tally],
    conds: &[Condition],
    cars: &[VehicleConfig],
    seeds: &[u64],
) -> Res<()> {
    use std::fmt::Write as _;
    let mut csv = String::from(
        "condition,car,seed,segment,true_coordinate,estimated_coordinate,true_class,estimated_class\n",
    );
    let order = DriveOrder::new(cars.len(), seeds.len());
    for (i, t) in tallies.iter().enumerate() {
        let (ci, k, si) = order.parts(i);
        let (cond, car, seed) = (&conds[ci], &cars[k], seeds[si]);
        for (k, truth, est, c_true, c_est) in &t.segment_rows {
            let _ = writeln!(
                csv,
                "{},{},{seed},{k},{truth:.4},{est:.4},{c_true},{c_est}",
                cond.name, car.name
            );
        }
    }
    std::fs::write(path, csv).map_err(|e| format!("{}: {e}", path.display()))
}

/// Quantile `q` (0..1) of `v` by the nearest-rank rule; `None` when empty.
fn quantile(v: &mut [f32], q: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f32::total_cmp);
    let i = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1;
    Some(f64::from(v[i]))
}

/// One identification, compared with the preset it was simulated from.
#[derive(Debug, Clone, Serialize)]
struct CalibrationRow {
    car: String,
    seed: u64,
    m_s_err_pct: f64,
    m_us_err_pct: f64,
    k_s_err_pct: f64,
    k_t_err_pct: f64,
    /// The self-calibration's stated relative standard errors of m_us and k_t, %.
    stated_se_pct: Option<(f64, f64)>,
    /// Whether the self-calibration found the channels as installed (every lag, the
    /// deflection's scale within 1 %; the identity without `--installed`).
    channels_found: bool,
    /// The correction the self-calibration found, in words.
    channels: String,
}

#[derive(Debug, Clone, Serialize)]
struct ConditionRow {
    name: String,
    what: String,
    drives: usize,
    scored_samples: u64,
    exact_pct: Option<f64>,
    within_one_pct: Option<f64>,
    gd_err_median_class: Option<f64>,
    gd_err_p90_class: Option<f64>,
    w_err_median: Option<f64>,
    w_err_p90: Option<f64>,
    event_samples: u64,
    event_exact_pct: Option<f64>,
    /// Events on the roads driven, and the share of them reported, %.
    events_true: u64,
    events_found_pct: Option<f64>,
    /// Event reports, and those not on any event per km of road driven.
    events_reported: u64,
    false_events_per_km: Option<f64>,
    target_exact_pct: Option<f64>,
    /// The information ceiling of the exact accuracy, % ([`Ceiling`]): live, whole stretch.
    ceiling_live_pct: Option<f64>,
    ceiling_whole_pct: Option<f64>,
    /// Road segments scored ([`SEGMENT_M`]), exact and ±1-class accuracy of their class, %, and
    /// the median |Δ class| of their Gd(n0).
    segments: u64,
    segment_exact_pct: Option<f64>,
    segment_within_one_pct: Option<f64>,
    segment_gd_err_median_class: Option<f64>,
    /// How the segments' errors are shared between the full-size cars, which drive the same
    /// roads ([`SharedSegmentErrors`]; `None` with fewer than two of them).
    segment_errors_shared: Option<SharedSegmentErrors>,
    /// Exact accuracy per car, %.
    per_car_exact_pct: Vec<(String, Option<f64>)>,
    /// The live information ceiling per car, % (the cars drive their roads at their own scale).
    per_car_ceiling_live_pct: Vec<(String, Option<f64>)>,
}

/// How the segments' Gd(n0) errors (estimated minus true class coordinate) are shared between
/// the full-size cars of a condition: they drive the same roads at the same speeds, each with
/// its own sensor noise and calibration, so their segments of the same index and seed cover the
/// same road.
#[derive(Debug, Clone, Copy, Serialize)]
struct SharedSegmentErrors {
    /// Standard deviation of the error over every full-size car's segments, class.
    sd_class: f64,
    /// Mean covariance of two cars' errors on the same segment over the variance.
    common_share: f64,
    /// What is each car's own: √(variance − covariance), class.
    own_sd_class: f64,
    /// When one car's segment is in the wrong class, how often another's is too, %.
    wrong_together_pct: Option<f64>,
}

/// [`SharedSegmentErrors`] of condition `ci`; `None` with fewer than two full-size cars or no
/// segment two of them share.
fn shared_segment_errors(
    tallies: &[Tally],
    ci: usize,
    cars: &[VehicleConfig],
    seeds: &[u64],
) -> Option<SharedSegmentErrors> {
    let order = DriveOrder::new(cars.len(), seeds.len());
    let full: Vec<usize> = (0..cars.len())
        .filter(|&k| cars[k].road_scale == 1.0)
        .collect();
    if full.len() < 2 {
        return None;
    }
    let rows = |k: usize, si: usize| &tallies[order.index(ci, k, si)].segment_rows;
    let error = |r: &(u64, f32, f32, u8, u8)| f64::from(r.2) - f64::from(r.1);
    let all: Vec<f64> = (0..seeds.len())
        .flat_map(|si| {
            full.iter()
                .flat_map(move |&k| rows(k, si).iter().map(error))
        })
        .collect();
    let n = all.len() as f64;
    let mean = all.iter().sum::<f64>() / n;
    let var = all.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / n;
    let (mut cov, mut pairs, mut wrong, mut together) = (0.0, 0u64, 0u64, 0u64);
    for si in 0..seeds.len() {
        for (i, &a) in full.iter().enumerate() {
            for &b in &full[i + 1..] {
                let other: std::collections::HashMap<u64, &(u64, f32, f32, u8, u8)> =
                    rows(b, si).iter().map(|r| (r.0, r)).collect();
                for ra in rows(a, si) {
                    let Some(rb) = other.get(&ra.0) else {
                        continue;
                    };
                    cov += (error(ra) - mean) * (error(rb) - mean);
                    pairs += 1;
                    let (wa, wb) = (ra.3 != ra.4, rb.3 != rb.4);
                    wrong += u64::from(wa) + u64::from(wb);
                    together += 2 * u64::from(wa && wb);
                }
            }
        }
    }
    if pairs == 0 || var.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return None;
    }
    let cov = cov / pairs as f64;
    Some(SharedSegmentErrors {
        sd_class: var.sqrt(),
        common_share: cov / var,
        own_sd_class: (var - cov).max(0.0).sqrt(),
        wrong_together_pct: pct(together, wrong),
    })
}

#[derive(Debug, Serialize)]
struct Report {
    title: String,
    calibration: String,
    date_utc: String,
    command: String,
    seeds: Vec<u64>,
    cars: Vec<String>,
    duration_s: f64,
    conditions: Vec<ConditionRow>,
    calibrations: Vec<CalibrationRow>,
    wall_time_s: f64,
}

fn pct(num: u64, den: u64) -> Option<f64> {
    mean_pct(num as f64, den)
}

/// `100 · sum / n`: the mean of `n` probabilities summed, in %.
fn mean_pct(sum: f64, n: u64) -> Option<f64> {
    (n > 0).then(|| 100.0 * sum / n as f64)
}

/// `100 · num / den` of each cell (0 for an empty denominator), `width` wide with one decimal
/// (none at width 4), joined by `sep`: one row of the diagnostics tables.
fn percent_row(cells: impl Iterator<Item = (u64, u64)>, width: usize, sep: &str) -> String {
    let digits = usize::from(width > 4);
    cells
        .map(|(num, den)| format!("{:width$.digits$}", 100.0 * num as f64 / den.max(1) as f64))
        .collect::<Vec<_>>()
        .join(sep)
}

fn fmt(x: Option<f64>, digits: usize) -> String {
    x.map_or("n/a".to_string(), |v| format!("{v:.digits$}"))
}

/// One row of a markdown table.
fn table_row(cells: &[String]) -> String {
    format!("| {} |\n", cells.join(" | "))
}

fn markdown(r: &Report) -> String {
    let mut s = String::new();
    s += &format!(
        "Real-world robustness suite — {} ({}), {}; cars {}; seeds {:?}; {} s drives; `{}`\n\n",
        r.title,
        r.calibration,
        r.date_utc,
        r.cars.join(", "),
        r.seeds,
        r.duration_s,
        r.command
    );
    s += "| condition | drives | exact % | ±1 % | median \\|log4(Ĝd/Gd)\\| | p90 | w err median | w err p90 | on events exact % | target exact % | ceiling % at the look-ahead / whole stretch |\n";
    s += "|---|---|---|---|---|---|---|---|---|---|---|\n";
    for c in &r.conditions {
        s += &table_row(&[
            c.name.clone(),
            c.drives.to_string(),
            fmt(c.exact_pct, 2),
            fmt(c.within_one_pct, 2),
            fmt(c.gd_err_median_class, 3),
            fmt(c.gd_err_p90_class, 3),
            fmt(c.w_err_median, 3),
            fmt(c.w_err_p90, 3),
            if c.event_samples > 0 {
                format!(
                    "{} ({} samples)",
                    fmt(c.event_exact_pct, 1),
                    c.event_samples
                )
            } else {
                "—".into()
            },
            c.target_exact_pct.map_or("—".into(), |t| format!("≥ {t}")),
            format!(
                "{} / {}",
                fmt(c.ceiling_live_pct, 2),
                fmt(c.ceiling_whole_pct, 2)
            ),
        ]);
    }
    s +=
        "\nExact accuracy per car, % (the ceiling at the look-ahead in brackets):\n\n| condition |";
    for car in &r.cars {
        s += &format!(" {car} |");
    }
    s += "\n|---|";
    s += &"---|".repeat(r.cars.len());
    s += "\n";
    for c in &r.conditions {
        s += &format!("| {} |", c.name);
        for ((_, v), (_, ceiling)) in c.per_car_exact_pct.iter().zip(&c.per_car_ceiling_live_pct) {
            s += &format!(" {} ({}) |", fmt(*v, 2), fmt(*ceiling, 2));
        }
        s += "\n";
    }
    s += "\nEvent reports (a report within 3 m of an event on the road is on it):\n\n| condition | events on the road | of them reported % | reports | reports on no event per km |\n|---|---|---|---|---|\n";
    for c in &r.conditions {
        s += &table_row(&[
            c.name.clone(),
            c.events_true.to_string(),
            fmt(c.events_found_pct, 1),
            c.events_reported.to_string(),
            fmt(c.false_events_per_km, 2),
        ]);
    }
    s += &format!(
        "\nRoad segments of {SEGMENT_M} m (full size), as a map receives them (the class reported over most of the segment's length, against the true class of most of its length; how their Gd(n0) errors are shared between the full-size cars, which drive the same roads: the errors' sd, the share of their variance two cars have in common on the same segment, each car's own sd, and how often another car's segment is wrong when one's is):\n\n| condition | segments | exact % | ±1 % | median \\|log4(Ĝd/Gd)\\| | error sd, class | common to two cars | own sd | wrong together % |\n|---|---|---|---|---|---|---|---|---|\n"
    );
    for c in &r.conditions {
        let shared = c.segment_errors_shared;
        s += &table_row(&[
            c.name.clone(),
            c.segments.to_string(),
            fmt(c.segment_exact_pct, 2),
            fmt(c.segment_within_one_pct, 2),
            fmt(c.segment_gd_err_median_class, 3),
            fmt(shared.map(|e| e.sd_class), 3),
            fmt(shared.map(|e| e.common_share), 2),
            fmt(shared.map(|e| e.own_sd_class), 3),
            fmt(shared.and_then(|e| e.wrong_together_pct), 1),
        ]);
    }
    s += "\nConditions:\n\n";
    for c in &r.conditions {
        s += &format!("- `{}`: {}\n", c.name, c.what);
    }
    s += "\nIdentification errors (calibration drive → identified, vs the preset it was simulated from), %, with the self-calibration's stated standard errors:\n\n| car | seed | m_s | m_us | k_s | k_t | stated SE m_us / k_t |\n|---|---|---|---|---|---|---|\n";
    for c in &r.calibrations {
        let stated = c
            .stated_se_pct
            .map_or("—".to_string(), |(m, k)| format!("{m:.1} / {k:.1}"));
        s += &format!(
            "| {} | {} | {:+.2} | {:+.2} | {:+.2} | {:+.2} | {stated} |\n",
            c.car, c.seed, c.m_s_err_pct, c.m_us_err_pct, c.k_s_err_pct, c.k_t_err_pct
        );
    }
    s += &format!("\nWall time {:.0} s.\n", r.wall_time_s);
    s
}

fn utc_now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let t = roadprof_estimator::civil::utc_from_unix_s(secs);
    format!(
        "{:04}-{:02}-{:02} {:02}:{:02} UTC",
        t.year, t.month, t.day, t.hour, t.minute
    )
}

struct Args {
    quick: bool,
    seeds: u64,
    /// First seed (`--first-seed`; seeds are first..first + seeds).
    first_seed: u64,
    /// `--by-distance`: print the misclassified share by distance into the stretch (how much
    /// of the error is detection delay after a change and how much is the stable stretch).
    by_distance: bool,
    /// `--by-change`: print the misclassified share by signed distance to the nearest class
    /// change, up and down steps apart, and far from changes by speed.
    by_change: bool,
    /// `--true-road`: the classifier reads the true road instead of the observer's estimate
    /// (what the classifier alone can do; the difference is the observer's cost).
    true_road: bool,
    cars: Vec<String>,
    conditions: Option<Vec<String>>,
    duration_s: Option<f64>,
    jobs: usize,
    out: std::path::PathBuf,
    /// `--segment-rows FILE`: every scored segment as a CSV row (condition, car, seed, index,
    /// true and estimated class coordinate, true and estimated class), for studying how the
    /// segments' errors are shared between cars on the same road.
    segment_rows: Option<std::path::PathBuf>,
    /// `--calibration truth`: the truth-based fit instead of the self-calibration.
    with_truth: bool,
    /// `--calibration-s`: length of each calibration drive, s.
    calibration_s: f64,
    /// `--calibration-waviness W`: every stretch of the calibration drives at waviness W (a
    /// road network built one way) instead of 1.8–2.3 per stretch.
    calibration_waviness: Option<f64>,
    /// `--calibration-patchiness SD,L`: the calibration drives' roughness wanders as the
    /// `patchy` conditions' does (ln-power sd, correlation length m).
    calibration_patchiness: Option<(f64, f64)>,
    /// `--sample-rate HZ`: the sensors' output rate of every drive (default 200 Hz).
    sample_rate_hz: f64,
    /// `--calibration-offsets`: the calibration drives read through the car's offset sensors
    /// (those of the `offsets` condition, without a payload).
    calibration_offsets: bool,
    /// `--calibration-hills G`: the calibration drives on a hilly road, grades up to ±G
    /// (fraction), as the `hills` condition's.
    calibration_hills: Option<f64>,
    /// `--calibration-smooth`: the calibration drives on A–B roads instead of B–D.
    calibration_smooth: bool,
    /// `--installed`: every drive, calibration drives included, read through the car's
    /// installation ([`installation`]): channels late or early or reversed, the deflection on a
    /// linkage.
    installed: bool,
    /// The self-calibration's settings: `--whiten-taps N` (0: the calibration road taken as
    /// w = 2), `--iv-weight-window-m M` (the wheel's rows weighted, 0 = not).
    self_calib: SelfCalibSettings,
    /// Method settings (defaults; `--prior-sd`, `--band-lo`).
    settings: MethodSettings,
}

fn parse_args() -> Res<Args> {
    let mut a = Args {
        quick: false,
        seeds: 5,
        first_seed: 1,
        by_distance: false,
        by_change: false,
        true_road: false,
        cars: PRESET_NAMES.iter().map(|s| s.to_string()).collect(),
        conditions: None,
        duration_s: None,
        jobs: std::thread::available_parallelism().map_or(2, |n| n.get().min(2)),
        out: "out/realworld-suite".into(),
        segment_rows: None,
        with_truth: false,
        calibration_s: 150.0,
        calibration_waviness: None,
        calibration_patchiness: None,
        sample_rate_hz: 200.0,
        calibration_offsets: false,
        calibration_hills: None,
        calibration_smooth: false,
        installed: false,
        self_calib: SelfCalibSettings::default(),
        settings: MethodSettings::default(),
    };
    let list = |s: String| s.split(',').map(str::to_string).collect::<Vec<_>>();
    let mut it = std::env::args().skip(1);
    let mut seeds_given = false;
    while let Some(x) = it.next() {
        let mut val = || it.next().ok_or(format!("{x}: missing value"));
        let num = |v: String, what: &str| -> Res<f64> {
            v.parse::<f64>()
                .ok()
                .filter(|n| n.is_finite() && *n > 0.0)
                .ok_or(format!("{what} {v}: expected a positive number"))
        };
        // A positive number within [lo, hi] (`unit` names them in the error).
        let within = |v: String, what: &str, (lo, hi): (f64, f64), unit: &str| -> Res<f64> {
            let n = num(v, what)?;
            if (lo..=hi).contains(&n) {
                Ok(n)
            } else {
                Err(format!("{what} {n}: expected {lo} .. {hi}{unit}"))
            }
        };
        match x.as_str() {
            "--quick" => a.quick = true,
            "--seeds" => {
                a.seeds = num(val()?, "--seeds")? as u64;
                seeds_given = true;
            }
            "--by-distance" => a.by_distance = true,
            "--by-change" => a.by_change = true,
            "--calibration-offsets" => a.calibration_offsets = true,
            "--calibration-smooth" => a.calibration_smooth = true,
            "--calibration-hills" => {
                a.calibration_hills = Some(within(val()?, "--calibration-hills", (0.0, 0.3), "")?);
            }
            "--installed" => a.installed = true,
            "--true-road" => a.true_road = true,
            // Decided as a replay or a map can (a later --spatial still changes it).
            "--smooth" => {
                a.settings.classifier.spatial = a.settings.classifier.spatial.clone().smoothed()
            }
            "--first-seed" => a.first_seed = num(val()?, "--first-seed")? as u64,
            "--spatial" => {
                // KEY=VALUE on the spatial classifier's settings (a JSON value), e.g.
                // --spatial max_average_m=100
                let mode = a.settings.classifier.spatial.mode;
                a.settings.classifier.spatial =
                    with_setting(&a.settings.classifier.spatial, &val()?, "--spatial")?;
                a.settings.classifier.spatial.mode = mode;
            }
            "--kalman" => {
                // KEY=VALUE on the Kalman observer's settings, e.g. --kalman smoother_lag_s=0.1
                a.settings.observer.kalman =
                    with_setting(&a.settings.observer.kalman, &val()?, "--kalman")?;
            }
            "--cars" => a.cars = list(val()?),
            "--conditions" => a.conditions = Some(list(val()?)),
            "--duration" => a.duration_s = Some(num(val()?, "--duration")?),
            "--calibration-s" => {
                a.calibration_s = within(val()?, "--calibration-s", (30.0, 3600.0), " s")?;
            }
            "--calibration-patchiness" => {
                let v = val()?;
                let parts: Vec<f64> = v
                    .split(',')
                    .map(|x| num(x.to_string(), "--calibration-patchiness"))
                    .collect::<Res<_>>()?;
                match parts[..] {
                    [sd, len] if (0.0..=3.0).contains(&sd) && (0.1..=1e5).contains(&len) => {
                        a.calibration_patchiness = Some((sd, len));
                    }
                    _ => {
                        return Err(format!(
                            "--calibration-patchiness {v}: expected SD,L with SD 0 .. 3 and L 0.1 .. 1e5 m"
                        ));
                    }
                }
            }
            "--sample-rate" => {
                a.sample_rate_hz = within(val()?, "--sample-rate", (50.0, 2000.0), " Hz")?;
            }
            "--calibration-waviness" => {
                a.calibration_waviness =
                    Some(within(val()?, "--calibration-waviness", (1.0, 3.0), "")?);
            }
            "--whiten-taps" => {
                let v = val()?;
                a.self_calib.whiten_taps = v
                    .parse()
                    .map_err(|_| format!("--whiten-taps {v}: expected a whole number"))?;
            }
            "--max-rel-std-err" => {
                a.self_calib.max_rel_std_err =
                    within(val()?, "--max-rel-std-err", (0.01, 1.0), "")?;
            }
            "--grade-window-m" => {
                let v = val()?;
                a.self_calib.grade_window_m = v
                    .parse()
                    .ok()
                    .filter(|m: &f64| (0.0..=1e4).contains(m))
                    .ok_or(format!(
                        "--grade-window-m {v}: expected 0 (kept) .. 10000 m"
                    ))?;
            }
            "--iv-weight-window-m" => {
                let m = num(val()?, "--iv-weight-window-m")?;
                if !(0.0..=1000.0).contains(&m) {
                    return Err(format!("--iv-weight-window-m {m}: expected 0 .. 1000 m"));
                }
                a.self_calib.iv_weight_window_m = m;
            }
            "--jobs" => a.jobs = num(val()?, "--jobs")? as usize,
            "--out" => a.out = val()?.into(),
            "--segment-rows" => a.segment_rows = Some(val()?.into()),
            "--prior-sd" => {
                let v: f64 = val()?
                    .parse()
                    .map_err(|_| "--prior-sd: expected a number")?;
                a.settings.classifier.spatial.waviness_prior_sd = v;
            }
            "--band-lo" => {
                a.settings.classifier.spatial.band_cycles_per_m.0 = num(val()?, "--band-lo")?;
            }
            "--calibration" => {
                a.with_truth = match val()?.as_str() {
                    "self" => false,
                    "truth" => true,
                    v => return Err(format!("--calibration {v}: expected self or truth")),
                }
            }
            "-h" | "--help" => {
                return Err("usage: realworld_suite [--quick] [--seeds N] [--cars a,b] \
                     [--conditions a,b] [--duration S] [--jobs N] [--out DIR] [--calibration self|truth] [--calibration-s S] [--calibration-waviness W] [--calibration-patchiness SD,L] [--calibration-offsets] [--calibration-hills G] [--calibration-smooth] [--installed] [--sample-rate HZ] [--whiten-taps N] [--grade-window-m M] [--max-rel-std-err F] [--iv-weight-window-m M] [--prior-sd SD] [--band-lo C_PER_M] \
                     [--first-seed N] [--spatial KEY=VALUE] [--kalman KEY=VALUE] [--by-distance] [--by-change] [--true-road] [--smooth] [--segment-rows FILE]"
                    .into());
            }
            other => return Err(format!("unknown argument {other}")),
        }
    }
    a.settings.validate().map_err(|e| e.to_string())?;
    if a.quick && !seeds_given {
        a.seeds = 2;
    }
    Ok(a)
}

fn main() {
    if let Err(e) = real_main() {
        eprintln!("realworld_suite: {e}");
        std::process::exit(1);
    }
}

fn real_main() -> Res<()> {
    let args = parse_args()?;
    let _ = METHOD_SETTINGS.set(args.settings.clone());
    let t0 = Instant::now();
    let duration = args
        .duration_s
        .unwrap_or(if args.quick { 150.0 } else { 300.0 });
    let mut conds = conditions();
    if let Some(names) = &args.conditions {
        for n in names {
            if !conds.iter().any(|c| c.name == n) {
                let valid: Vec<&str> = conds.iter().map(|c| c.name).collect();
                return Err(format!(
                    "unknown condition {n}; valid: {}",
                    valid.join(", ")
                ));
            }
        }
        conds.retain(|c| names.iter().any(|n| n == c.name));
    }
    let cars: Vec<VehicleConfig> = args
        .cars
        .iter()
        .map(|n| VehicleConfig::preset(n).map_err(|e| e.to_string()))
        .collect::<Res<_>>()?;
    let seeds: Vec<u64> = (args.first_seed..args.first_seed + args.seeds).collect();
    let classes = &IsoClass::ALL[..5];

    let order = DriveOrder::new(cars.len(), seeds.len());
    let n_cal = order.calibrations();
    let n_drives = n_cal * conds.len();
    let bar = ProgressBar::new((n_cal + n_drives) as u64);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} eta {eta} {msg}")
            .map_err(|e| e.to_string())?
            .progress_chars("=> "),
    );
    let run_jobs = |n: usize, f: &(dyn Fn(usize) -> Res<()> + Sync)| -> Res<()> {
        let next = AtomicUsize::new(0);
        let failure: Mutex<Option<String>> = Mutex::new(None);
        std::thread::scope(|s| {
            for _ in 0..args.jobs.max(1) {
                s.spawn(|| {
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        if i >= n {
                            break;
                        }
                        if let Err(e) = f(i) {
                            if let Ok(mut g) = failure.lock() {
                                g.get_or_insert(e);
                            }
                            next.store(n, Ordering::Relaxed);
                        }
                        bar.inc(1);
                    }
                });
            }
        });
        match failure.into_inner() {
            Ok(Some(e)) => Err(e),
            _ => Ok(()),
        }
    };

    // 1. Calibrations, one per car and seed.
    let refusals: Mutex<Vec<String>> = Mutex::new(Vec::new());
    let calibrated: Vec<Mutex<Option<(VehicleConfig, CalibrationRow)>>> =
        (0..n_cal).map(|_| Mutex::new(None)).collect();
    bar.set_message("calibrating");
    run_jobs(n_cal, &|i| {
        let (_, k, si) = order.parts(i);
        let (car, seed) = (&cars[k], seeds[si]);
        let cal = calibration_drive(car, seed, &args)?;
        let cal = if args.installed {
            installed(cal, seed)
        } else {
            cal
        };
        let fit = calibrate(
            &cal,
            car.road_scale,
            &car.name,
            args.with_truth,
            &args.self_calib,
        );
        let (v, stated_se_pct) = match fit {
            Ok(v) => v,
            Err(e) => {
                // A refused calibration is a result: reported, its car's drives left unscored.
                if let Ok(mut r) = refusals.lock() {
                    r.push(format!("{} seed {seed}: {e}", car.name));
                }
                return Ok(());
            }
        };
        // Through an installation the fit finds the car of the force's scale.
        let (found, force_scale) = match args.installed {
            true => installation(seed),
            false => (SensorAlignment::IDENTITY, 1.0),
        };
        let rel = |a: f64, b: f64| 100.0 * (a / force_scale / b - 1.0);
        let (p, q) = (&v.quarter_car, &car.quarter_car);
        let s = &v.sensors;
        let row = CalibrationRow {
            car: car.name.clone(),
            seed,
            m_s_err_pct: rel(p.m_s_kg, q.m_s_kg),
            m_us_err_pct: rel(p.m_us_kg, q.m_us_kg),
            k_s_err_pct: rel(p.k_s_n_per_m, q.k_s_n_per_m),
            k_t_err_pct: rel(p.k_t_n_per_m, q.k_t_n_per_m),
            stated_se_pct,
            channels_found: SensorAlignment {
                deflection_scale: found.deflection_scale,
                ..*s
            } == found
                && (s.deflection_scale / found.deflection_scale - 1.0).abs() < 0.01,
            channels: s.describe(v.sample_rate_hz),
        };
        if let Ok(mut g) = calibrated[i].lock() {
            *g = Some((v, row));
        }
        Ok(())
    })?;
    let calibrated: Vec<Option<(VehicleConfig, CalibrationRow)>> = calibrated
        .into_iter()
        .map(|m| m.into_inner().ok().flatten())
        .collect();
    let mut refusals = refusals.into_inner().unwrap_or_default();
    refusals.sort();

    // 2. Drives: condition × car × seed.
    let tallies: Vec<Mutex<Tally>> = (0..n_drives)
        .map(|_| Mutex::new(Tally::default()))
        .collect();
    bar.set_message("driving");
    run_jobs(n_drives, &|i| {
        let (ci, k, si) = order.parts(i);
        let cal = order.index(0, k, si);
        let (cond, car, seed) = (&conds[ci], &cars[k], seeds[si]);
        let Some((vehicle, _)) = &calibrated[cal] else {
            return Ok(());
        };
        let p = plan(cond, car, seed, duration, classes)?;
        // The same sensor noise for every condition of a car and seed: only the condition moves.
        let drive = simulate(
            &p,
            seed.wrapping_mul(7919) ^ ((cal as u64) << 32),
            args.sample_rate_hz,
        )
        .map_err(|e| format!("{} {} seed {seed}: {e}", cond.name, car.name))?;
        let drive = if args.installed {
            installed(drive, seed)
        } else {
            drive
        };
        let v = vehicle.at_rate(drive.sample_rate_hz);
        let est = if args.true_road {
            classify_true_road(&v, &drive.samples)?
        } else {
            run_pipeline(&v, &drive.samples)?
        };
        let t = score(
            &p,
            &drive,
            &est,
            &Ceiling::new(&args.settings.classifier.spatial, cond),
        );
        if let Ok(mut g) = tallies[i].lock() {
            *g = t;
        }
        Ok(())
    })?;
    bar.finish_and_clear();
    let tallies: Vec<Tally> = tallies
        .into_iter()
        .map(|m| m.into_inner().unwrap_or_default())
        .collect();
    if let Some(path) = &args.segment_rows {
        write_segment_rows(path, &tallies, &conds, &cars, &seeds)?;
    }

    let mut rows = Vec::new();
    for (ci, cond) in conds.iter().enumerate() {
        let mut all = Tally::default();
        let mut per_car = Vec::new();
        let mut per_car_ceiling = Vec::new();
        for (k, car) in cars.iter().enumerate() {
            let mut c = Tally::default();
            for si in 0..seeds.len() {
                c.add(&tallies[order.index(ci, k, si)]);
            }
            per_car.push((car.name.clone(), pct(c.right, c.scored)));
            per_car_ceiling.push((car.name.clone(), mean_pct(c.ceiling_live, c.scored)));
            all.add(&c);
        }
        if args.by_distance {
            let tot: u64 = all.diag.iter().map(|d| d[1]).sum();
            eprintln!(
                "{:15} misclassified % at < 2, 5, 10, 25, 50, > 50 m into the stretch: {} | share of the errors, %: {}",
                cond.name,
                percent_row(all.diag.iter().map(|d| (d[1], d[0])), 5, " "),
                percent_row(all.diag.iter().map(|d| (d[1], tot)), 4, " ")
            );
        }
        if args.by_change {
            let tot: u64 = all.by_change.iter().flatten().map(|c| c[1]).sum();
            let scored: u64 = all.by_change.iter().flatten().map(|c| c[0]).sum();
            eprintln!(
                "{:15} by signed distance to the nearest class change, bins < {:?} m; all scored {} errors {} ({:.2} %)",
                cond.name,
                CHANGE_BINS,
                scored,
                tot,
                100.0 * tot as f64 / scored.max(1) as f64
            );
            for (dir, name) in [(0, "up  "), (1, "down")] {
                let row = &all.by_change[dir];
                eprintln!(
                    "  {name} err %   {}",
                    percent_row(row.iter().map(|c| (c[1], c[0])), 6, "")
                );
                eprintln!(
                    "  {name} share % {}",
                    percent_row(row.iter().map(|c| (c[1], tot)), 6, "")
                );
                eprintln!(
                    "  {name} other%  {}",
                    percent_row(row.iter().map(|c| (c[2], c[1])), 6, "")
                );
            }
            let ceiling_err: Vec<String> = all
                .by_speed
                .iter()
                .zip(&all.by_speed_ceiling_err)
                .map(|(c, e)| format!("{:5.1}", mean_pct(*e, c[0]).unwrap_or(0.0)))
                .collect();
            eprintln!(
                "  far from changes (> 25 m) by speed < {:?} m/s: err % {} | live ceiling's err % {} | share of scored % {} | errors below truth % {}",
                SPEED_BINS,
                percent_row(all.by_speed.iter().map(|c| (c[1], c[0])), 5, " "),
                ceiling_err.join(" "),
                percent_row(all.by_speed.iter().map(|c| (c[0], scored)), 5, " "),
                percent_row(all.by_speed.iter().map(|c| (c[2], c[1])), 5, " ")
            );
            let mean = |cells: &[(f64, u64)]| -> String {
                cells
                    .iter()
                    .map(|(sum, n)| match n {
                        0 => "    —".to_string(),
                        n => format!("{:+6.3}", sum / *n as f64),
                    })
                    .collect::<Vec<_>>()
                    .join(" ")
            };
            eprintln!(
                "  mean signed Gd(n0) error, classes, by speed < {:?} m/s: {} | by true w < {:?}: {} | by true class A..H: {}",
                SPEED_BINS,
                mean(&all.bias_by_speed),
                W_BINS,
                mean(&all.bias_by_w),
                mean(&all.bias_by_class)
            );
        }
        rows.push(ConditionRow {
            name: cond.name.into(),
            what: cond.what.into(),
            drives: all.drives,
            scored_samples: all.scored,
            exact_pct: pct(all.right, all.scored),
            within_one_pct: pct(all.within_one, all.scored),
            gd_err_median_class: quantile(&mut all.gd_err, 0.5),
            gd_err_p90_class: quantile(&mut all.gd_err, 0.9),
            w_err_median: quantile(&mut all.w_err, 0.5),
            w_err_p90: quantile(&mut all.w_err, 0.9),
            event_samples: all.event_samples,
            event_exact_pct: pct(all.event_right, all.event_samples),
            events_true: all.events_true,
            events_found_pct: pct(all.events_found, all.events_true),
            events_reported: all.events_reported,
            false_events_per_km: (all.km > 0.0)
                .then(|| (all.events_reported - all.events_reported_true) as f64 / all.km),
            target_exact_pct: cond.target_exact_pct,
            ceiling_live_pct: mean_pct(all.ceiling_live, all.scored),
            ceiling_whole_pct: mean_pct(all.ceiling_whole, all.scored),
            segments: all.segments,
            segment_exact_pct: pct(all.segments_right, all.segments),
            segment_within_one_pct: pct(all.segments_within_one, all.segments),
            segment_gd_err_median_class: quantile(&mut all.segment_gd_err, 0.5),
            segment_errors_shared: shared_segment_errors(&tallies, ci, &cars, &seeds),
            per_car_exact_pct: per_car,
            per_car_ceiling_live_pct: per_car_ceiling,
        });
    }
    let command: Vec<String> = std::env::args().skip(1).collect();
    let report = Report {
        title: if args.quick { "quick" } else { "full" }.into(),
        calibration: if args.with_truth {
            TRUTH_CALIBRATION_LABEL
        } else {
            CALIBRATION_LABEL
        }
        .into(),
        date_utc: utc_now(),
        command: format!(
            "cargo run --release -p roadprof-estimator --example realworld_suite --{}{}",
            if command.is_empty() { "" } else { " " },
            command.join(" ")
        ),
        seeds,
        cars: cars.iter().map(|c| c.name.clone()).collect(),
        duration_s: duration,
        conditions: rows,
        calibrations: calibrated.into_iter().flatten().map(|c| c.1).collect(),
        wall_time_s: t0.elapsed().as_secs_f64(),
    };
    let mut md = markdown(&report);
    let found = report
        .calibrations
        .iter()
        .filter(|c| c.channels_found)
        .count();
    if found < report.calibrations.len() || args.installed {
        md.push_str(&format!(
            "\nChannels found as {}: {found} of {} calibrations.\n",
            if args.installed {
                "installed (`--installed`)"
            } else {
                "recorded (in step, the deflection the travel)"
            },
            report.calibrations.len()
        ));
    }
    if !refusals.is_empty() {
        md.push_str("\nRefused calibrations (those cars' drives of that seed are not scored):\n\n");
        for r in &refusals {
            md.push_str(&format!("- {r}\n"));
        }
    }
    print!("{md}");
    std::fs::create_dir_all(&args.out).map_err(|e| format!("{}: {e}", args.out.display()))?;
    let md_path = args.out.join("realworld_suite.md");
    let json_path = args.out.join("realworld_suite.json");
    std::fs::write(&md_path, &md).map_err(|e| format!("{}: {e}", md_path.display()))?;
    let json = serde_json::to_string_pretty(&report).map_err(|e| e.to_string())?;
    std::fs::write(&json_path, json).map_err(|e| format!("{}: {e}", json_path.display()))?;
    eprintln!("wrote {} and {}", md_path.display(), json_path.display());
    Ok(())
}
