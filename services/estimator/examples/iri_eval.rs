//! IRI from the suspension (issue 9, item 4): how close the IRI of the *estimated* road comes to
//! the IRI of the true road, per 100 m.
//!
//! ```text
//! cargo run --release -p roadprof-estimator --example iri_eval -- \
//!     [--seeds N] [--duration S] [--car sedan] [--dx 0.05] [--segment 100]
//!     [--self-calibrate] [--payload FRACTION]
//! ```
//!
//! Per seed: a measured-like road from [`roadprof_estimator::road_ifft`] (stretches of 80–300 m,
//! classes A–D weighted to B and C, Gd(n0) log-uniform inside the class, waviness 1.8–2.3, a few
//! potholes, speed bumps and expansion joints), driven at random speeds of 30–80 km/h without
//! stops by the preset car with realistic sensor noise (200 Hz). The default estimator
//! ([`methods::build_pipeline`], default settings) runs on the noisy sensor columns, with as its
//! vehicle file either the preset car itself (default: the car is known exactly) or, with
//! `--self-calibrate`, the car identified by [`self_calibrate`] from the sensor columns of its own
//! 150 s calibration drive on another road of the same kind (no truth used); `--payload 0.2`
//! makes the driven car 20 % heavier than the calibrated one. The estimate's road its `z_r_hat_m` is placed on distance by integrating the speed column
//! and resampled every `dx` by linear interpolation. The IRI per segment of that profile is
//! compared with the IRI of
//! - **truth**: the true road, read from the generator on the same `dx` grid (the target);
//! - **truth@200Hz**: the true road column `z_r_true` of the drive, put on distance and
//!   resampled exactly as the estimate is — what a perfect estimator could reach at 200 Hz.
//!
//! Segments whose 100 m hold no data (the first metres) are skipped; the drive's first segment
//! also carries the observer's start-up. Prints the error distribution per reference and the
//! same for the IRI computed on band-limited versions of the true road, to show which
//! wavelengths the estimate is missing.

use roadprof_estimator::drive::Drive;
use roadprof_estimator::drive::DriveSample;
use roadprof_estimator::identify::{SelfCalibSettings, self_calibrate};
use roadprof_estimator::iri::iri_profile;
use roadprof_estimator::iso8608::IsoClass;
use roadprof_estimator::methods::{self, MethodSettings};
use roadprof_estimator::sim::road_ifft::{
    EventKind, RoadEvent, RoughDrive, RoughRoad, RoughRoadSpec, Stretch, class_band_m3,
    random_speed_profile,
};
use roadprof_estimator::sim::{
    DampingSchedule, DriveSimulator, KMH_TO_MPS, Rng, SimulationOptions, collect,
};
use roadprof_estimator::vehicle::{QuarterCarParams, SensorNoise, VehicleConfig};

type Res<T> = std::result::Result<T, String>;

struct Args {
    seeds: u64,
    duration_s: f64,
    car: String,
    dx_m: f64,
    segment_m: f64,
    self_calibrate: bool,
    payload: f64,
}

fn parse_args() -> Res<Args> {
    let mut a = Args {
        seeds: 4,
        duration_s: 300.0,
        car: "sedan".into(),
        dx_m: 0.05,
        segment_m: 100.0,
        self_calibrate: false,
        payload: 0.0,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().ok_or(format!("{flag} needs a value"));
        let num = |v: String| {
            v.parse::<f64>()
                .map_err(|_| format!("{flag} {v}: not a number"))
        };
        match flag.as_str() {
            "--seeds" => a.seeds = num(value()?)? as u64,
            "--duration" => a.duration_s = num(value()?)?,
            "--car" => a.car = value()?,
            "--dx" => a.dx_m = num(value()?)?,
            "--segment" => a.segment_m = num(value()?)?,
            "--self-calibrate" => a.self_calibrate = true,
            "--payload" => a.payload = num(value()?)?,
            other => return Err(format!("unknown argument {other}")),
        }
    }
    Ok(a)
}

/// A measured-like road longer than `length_m`, and its events.
fn road(rng: &mut Rng, length_m: f64) -> Res<RoughRoad> {
    // Paved roads are mostly B and C; some A (new surface) and D (worn).
    const MIX: [(IsoClass, f64); 4] = [
        (IsoClass::A, 0.15),
        (IsoClass::B, 0.4),
        (IsoClass::C, 0.35),
        (IsoClass::D, 0.1),
    ];
    let mut stretches = Vec::new();
    let mut total = 0.0;
    while total < length_m {
        let u = rng.uniform();
        let mut acc = 0.0;
        let class = MIX
            .iter()
            .find(|(_, p)| {
                acc += p;
                u < acc
            })
            .map_or(IsoClass::D, |(c, _)| *c);
        let (lo, hi) = class_band_m3(class);
        let len = rng.uniform_range(80.0, 300.0);
        stretches.push(Stretch {
            class,
            length_m: len,
            gd_n0_m3: rng.uniform_range(lo.ln(), hi.ln()).exp(),
            waviness: rng.uniform_range(1.8, 2.3),
        });
        total += len;
    }
    let mut spec = RoughRoadSpec::new(rng.next_u64(), stretches);
    // About one event every 400 m: potholes, speed bumps and joints in turn.
    let mut at = rng.uniform_range(150.0, 400.0);
    let mut k = 0;
    while at < total - 50.0 {
        let (kind, len, height) = match k % 3 {
            0 => (
                EventKind::Pothole,
                rng.uniform_range(0.3, 1.0),
                -rng.uniform_range(0.02, 0.05),
            ),
            1 => (
                EventKind::SpeedBump,
                rng.uniform_range(2.5, 4.0),
                rng.uniform_range(0.05, 0.08),
            ),
            _ => (
                EventKind::ExpansionJoint,
                rng.uniform_range(0.03, 0.08),
                -rng.uniform_range(0.01, 0.02),
            ),
        };
        spec.events.push(RoadEvent {
            kind,
            start_m: at,
            length_m: len,
            height_m: height,
        });
        k += 1;
        at += rng.uniform_range(250.0, 550.0);
    }
    RoughRoad::build(&spec).map_err(|e| e.to_string())
}

/// A drive of `duration_s` at 30–80 km/h on a fresh road from `rng`, by the car `params`.
fn simulate(
    rng: &mut Rng,
    params: &QuarterCarParams,
    duration_s: f64,
    noise_seed: u64,
) -> Res<(RoughDrive, Drive)> {
    let speed = random_speed_profile(
        rng,
        duration_s,
        (30.0 * KMH_TO_MPS, 80.0 * KMH_TO_MPS),
        1.5,
        0,
    )
    .map_err(|e| e.to_string())?;
    let length = speed.distance_at(duration_s) + 20.0;
    let drive = RoughDrive {
        road: road(rng, length)?,
        speed,
    };
    let opts = SimulationOptions {
        noise: SensorNoise::REALISTIC,
        noise_seed,
        ..SimulationOptions::default()
    };
    let damping =
        DampingSchedule::constant(params.c_nominal_ns_per_m).map_err(|e| e.to_string())?;
    let sim = DriveSimulator::from_road(drive.clone(), damping, duration_s, params, &opts)
        .map_err(|e| e.to_string())?;
    Ok((drive, collect(sim, None).map_err(|e| e.to_string())?))
}

/// The vehicle file of the estimator: the preset, or the car self-calibrated from the sensor
/// columns of its own calibration drive.
fn vehicle_file(a: &Args, preset: &VehicleConfig, seed: u64) -> Res<VehicleConfig> {
    if !a.self_calibrate {
        return Ok(preset.clone());
    }
    let (_, cal) = simulate(
        &mut Rng::stream(seed, 0xCA1),
        &preset.quarter_car,
        150.0,
        seed ^ 0xCA1,
    )?;
    let id = self_calibrate(
        &cal.samples,
        cal.sample_rate_hz,
        &SelfCalibSettings::default(),
    )
    .map_err(|e| format!("self-calibration: {e}"))?;
    let v = VehicleConfig {
        name: format!("{} (self-calibrated)", a.car),
        quarter_car: id.params,
        noise: id.noise,
        arx: None,
        sensors: id.sensors,
        ..preset.clone()
    };
    v.validate().map_err(|e| e.to_string())?;
    Ok(v)
}

/// Distance of every sample from the speed column (trapezoid rule).
fn distances(samples: &[DriveSample]) -> Vec<f64> {
    let mut x = Vec::with_capacity(samples.len());
    let mut acc = 0.0;
    for (i, s) in samples.iter().enumerate() {
        if i > 0 {
            let p = &samples[i - 1].m;
            acc += 0.5 * (p.v_mps + s.m.v_mps) * (s.m.t_s - p.t_s);
        }
        x.push(acc);
    }
    x
}

/// `values` given at increasing distances `x`, linearly interpolated on the grid 0, dx, … ≤ x_end.
fn resample(x: &[f64], values: &[f64], dx: f64) -> Vec<f64> {
    let end = x.last().copied().unwrap_or(0.0);
    let n = (end / dx).floor() as usize + 1;
    let mut out = Vec::with_capacity(n);
    let mut j = 0;
    for i in 0..n {
        let xi = i as f64 * dx;
        while j + 2 < x.len() && x[j + 1] <= xi {
            j += 1;
        }
        let (x0, x1) = (x[j], x[j + 1]);
        let f = if x1 > x0 {
            ((xi - x0) / (x1 - x0)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        out.push(values[j] + f * (values[j + 1] - values[j]));
    }
    out
}

/// The profile `z` with its content outside the band [lo, hi] cycles/m removed (FFT brick wall,
/// mean and linear trend removed first), to see which wavelengths an IRI difference comes from.
fn band_limited(z: &[f64], dx: f64, lo: f64, hi: f64) -> Vec<f64> {
    use rustfft::FftPlanner;
    use rustfft::num_complex::Complex64;
    let n = z.len();
    let slope = (z[n - 1] - z[0]) / (n - 1) as f64;
    let mut buf: Vec<Complex64> = z
        .iter()
        .enumerate()
        .map(|(i, v)| Complex64::new(v - z[0] - slope * i as f64, 0.0))
        .collect();
    let mut planner = FftPlanner::new();
    planner.plan_fft_forward(n).process(&mut buf);
    for (k, c) in buf.iter_mut().enumerate() {
        let f = k.min(n - k) as f64 / (n as f64 * dx);
        if f < lo || f > hi {
            *c = Complex64::new(0.0, 0.0);
        }
    }
    planner.plan_fft_inverse(n).process(&mut buf);
    buf.iter().map(|c| c.re / n as f64).collect()
}

/// Relative errors (%) of `est` against `truth`, segment by segment.
fn errors(est: &[f64], truth: &[f64], dx: f64, segment: f64) -> Res<Vec<f64>> {
    Ok(pairs(est, truth, dx, segment)?
        .iter()
        .map(|(e, t)| 100.0 * (e / t - 1.0))
        .collect())
}

/// Per-segment IRI pairs (estimate, truth), full segments only.
fn pairs(est: &[f64], truth: &[f64], dx: f64, segment: f64) -> Res<Vec<(f64, f64)>> {
    let n = est.len().min(truth.len());
    let a = iri_profile(&est[..n], dx, 0.0, segment).map_err(|e| e.to_string())?;
    let b = iri_profile(&truth[..n], dx, 0.0, segment).map_err(|e| e.to_string())?;
    Ok(a.segments
        .iter()
        .zip(&b.segments)
        .filter(|(s, _)| s.end_m - s.start_m >= 0.999 * segment)
        .map(|(s, t)| (s.iri_m_per_km, t.iri_m_per_km))
        .collect())
}

fn summary(name: &str, e: &[f64]) {
    let mut abs: Vec<f64> = e.iter().map(|v| v.abs()).collect();
    abs.sort_by(f64::total_cmp);
    let q = |p: f64| abs[((p * (abs.len() - 1) as f64).round() as usize).min(abs.len() - 1)];
    let mean = e.iter().sum::<f64>() / e.len() as f64;
    let within = abs.iter().filter(|v| **v <= 8.0).count();
    println!(
        "{name:<34} {:>4} segments: median |err| {:5.1} %, p90 {:5.1} %, worst {:6.1} %, mean (signed) {:+5.1} %, within 8 %: {:3.0} %",
        e.len(),
        q(0.5),
        q(0.9),
        abs[abs.len() - 1],
        mean,
        100.0 * within as f64 / e.len() as f64
    );
}

fn main() {
    if let Err(e) = run() {
        eprintln!("iri_eval: {e}");
        std::process::exit(1);
    }
}

fn run() -> Res<()> {
    let a = parse_args()?;
    let car = VehicleConfig::preset(&a.car).map_err(|e| e.to_string())?;
    let (dx, seg) = (a.dx_m, a.segment_m);
    let mut vs_truth = Vec::new();
    let mut vs_sampled = Vec::new();
    let mut all_pairs = Vec::new();
    let bands: [(f64, f64, &str); 3] = [
        (1.0 / 30.0, 1.0 / 1.3, "1.3–30 m"),
        (1.0 / 60.0, 1.0, "1–60 m"),
        (0.0, 1.0 / 0.5, "> 0.5 m"),
    ];
    let mut band_errs: Vec<Vec<f64>> = vec![Vec::new(); bands.len()];
    println!(
        "car {} ({}, payload {:+.0} %), realistic noise, 200 Hz, 30–80 km/h, {} s per seed, dx {dx} m, {seg} m segments",
        a.car,
        if a.self_calibrate {
            "self-calibrated from its own calibration drive"
        } else {
            "its preset as the vehicle file"
        },
        100.0 * a.payload,
        a.duration_s
    );
    for seed in 1..=a.seeds {
        let vehicle = vehicle_file(&a, &car, seed)?;
        if a.self_calibrate {
            let (q, t) = (&vehicle.quarter_car, &car.quarter_car);
            let rel = |x: f64, y: f64| 100.0 * (x / y - 1.0);
            println!(
                "seed {seed}: self-calibrated m_s {:+.1} %, m_us {:+.1} %, k_s {:+.1} %, k_t {:+.1} %, c {:+.1} % (against the unloaded car)",
                rel(q.m_s_kg, t.m_s_kg),
                rel(q.m_us_kg, t.m_us_kg),
                rel(q.k_s_n_per_m, t.k_s_n_per_m),
                rel(q.k_t_n_per_m, t.k_t_n_per_m),
                rel(q.c_nominal_ns_per_m, t.c_nominal_ns_per_m)
            );
        }
        let mut truth_car = car.quarter_car.clone();
        truth_car.m_s_kg *= 1.0 + a.payload;
        let (drive, sampled) = simulate(
            &mut Rng::stream(seed, 0x1A1),
            &truth_car,
            a.duration_s,
            seed,
        )?;
        let mut pipe = methods::build_pipeline(
            methods::ObserverMethod::default(),
            methods::ClassifierMethod::default(),
            &vehicle,
            &MethodSettings::default(),
        )
        .map_err(|e| e.to_string())?;
        let mut z_hat = Vec::with_capacity(sampled.samples.len());
        for s in &sampled.samples {
            if let Some(e) = pipe.push(&s.m) {
                z_hat.push(e.road.z_r_hat_m);
            }
        }
        pipe.finish(&mut |e| z_hat.push(e.road.z_r_hat_m));
        let x = distances(&sampled.samples);
        let est = resample(&x, &z_hat, dx);
        let z_true_col: Vec<f64> = sampled
            .samples
            .iter()
            .map(|s| s.z_r_true_m.unwrap_or(0.0))
            .collect();
        let sampled_truth = resample(&x, &z_true_col, dx);
        let truth: Vec<f64> = (0..est.len())
            .map(|i| drive.road.height_at(i as f64 * dx))
            .collect();
        let e1 = errors(&est, &truth, dx, seg)?;
        let e2 = errors(&est, &sampled_truth, dx, seg)?;
        for (k, (lo, hi, _)) in bands.iter().enumerate() {
            let t = band_limited(&truth, dx, *lo, *hi);
            band_errs[k].extend(errors(&t, &truth, dx, seg)?);
        }
        let p = pairs(&est, &truth, dx, seg)?;
        for (k, (e, t)) in p.iter().enumerate() {
            if (e / t - 1.0).abs() > 0.08 {
                println!(
                    "seed {seed}: segment {:.0}–{:.0} m misses 8 %: estimate {e:.2} m/km, truth {t:.2} m/km ({:+.1} %)",
                    k as f64 * seg,
                    (k + 1) as f64 * seg,
                    100.0 * (e / t - 1.0)
                );
            }
        }
        let mean_true = p.iter().map(|p| p.1).sum::<f64>() / p.len() as f64;
        println!(
            "seed {seed}: {:.0} m, {} segments, true IRI mean {mean_true:.2} m/km (range {:.2}–{:.2})",
            x.last().copied().unwrap_or(0.0),
            p.len(),
            p.iter().map(|p| p.1).fold(f64::INFINITY, f64::min),
            p.iter().map(|p| p.1).fold(0.0, f64::max)
        );
        all_pairs.extend(p);
        vs_truth.extend(e1);
        vs_sampled.extend(e2);
    }
    println!();
    summary("estimate vs true road", &vs_truth);
    summary("estimate vs true road @200 Hz", &vs_sampled);
    for (k, (_, _, name)) in bands.iter().enumerate() {
        summary(
            &format!("true road band-limited {name} vs true"),
            &band_errs[k],
        );
    }
    println!("\nIRI per segment (estimate, truth), m/km, by true IRI:");
    all_pairs.sort_by(|a, b| a.1.total_cmp(&b.1));
    let step = (all_pairs.len() / 12).max(1);
    for p in all_pairs.iter().step_by(step) {
        println!(
            "  {:6.2}  {:6.2}  {:+6.1} %",
            p.0,
            p.1,
            100.0 * (p.0 / p.1 - 1.0)
        );
    }
    Ok(())
}
