//! Development harness for self-calibration: each car is identified twice from the same noisy
//! calibration drive, once from the sensor columns alone (`self_calib`) and once against the
//! true road (`qc_identify`), and both identified cars then classify the same standard noisy
//! drives (default methods, Kalman + spatial).
//!
//! ```text
//! cargo run --release -p roadprof-estimator --example self_calib_eval -- \
//!     [--cars sedan,suv,compact,inove,sedan:ms+20,sedan:kt-15,suv:mus+20] \
//!     [--cal calibration,urban,random-iso,highway] [--cal-seeds 5,6] \
//!     [--drives random-iso,speed-step,urban] [--drive-seeds 1,2] [--no-eval]
//! ```
//!
//! A car `NAME:ms+20` is the preset with m_s × 1.2 (`mus`, `kt`, `ks` likewise, `±P` in %).
//! Prints one line per identification (parameter errors of both fits, standard errors) and per
//! (car, calibration) the mean exact accuracy of each identified car over the drives.
//!
//! Environment knobs for experiments: `FS` (output sample rate, Hz; default 200), `BAND_HI` (top
//! of the simulated road's band, cycles/m), `NOISE` (pos,acc,force), `IVW`, `GRID`, `IV`
//! (first lag, lags) for the self-calibration's settings.

use std::time::Instant;

use roadprof_estimator::drive::{Drive, DriveSample};
use roadprof_estimator::identify::{SelfCalibSettings, identify_quarter_car, self_calibrate};
use roadprof_estimator::methods::{self, MethodSettings};
use roadprof_estimator::metrics::{EvaluationOptions, ScoredSample, evaluate};
use roadprof_estimator::pipeline::Estimate;
use roadprof_estimator::sim::{SimulationOptions, build_scenario, simulate};
use roadprof_estimator::vehicle::{SensorNoise, VehicleConfig};

fn car(spec: &str) -> VehicleConfig {
    let mut parts = spec.split(':');
    let name = parts.next().unwrap_or("sedan");
    let mut v = VehicleConfig::preset(name).unwrap_or_else(|e| panic!("{e}"));
    v.name = spec.to_string();
    for p in parts {
        let (key, pct) = p.split_at(p.find(['+', '-']).unwrap_or(p.len()));
        let f = 1.0
            + pct
                .parse::<f64>()
                .unwrap_or_else(|_| panic!("bad perturbation {p}"))
                / 100.0;
        let q = &mut v.quarter_car;
        match key {
            "ms" => q.m_s_kg *= f,
            "mus" => q.m_us_kg *= f,
            "kt" => q.k_t_n_per_m *= f,
            "ks" => q.k_s_n_per_m *= f,
            _ => panic!("unknown parameter {key}"),
        }
    }
    v
}

fn sim(v: &VehicleConfig, scenario: &str, seed: u64) -> Drive {
    let mut spec = build_scenario(scenario, v, seed).unwrap_or_else(|e| panic!("{e}"));
    if let Ok(hi) = std::env::var("BAND_HI")
        && let Some(sp) = spec.road.spatial.as_mut()
    {
        sp.band_cycles_per_m.1 = hi.parse().unwrap_or(2.83);
    }
    let noise = match std::env::var("NOISE") {
        Ok(t) => {
            let f: Vec<f64> = t.split(',').map(|x| x.parse().unwrap_or(0.0)).collect();
            SensorNoise {
                pos_m: f[0],
                acc_mps2: f[1],
                force_n: f[2],
            }
        }
        Err(_) => SensorNoise::REALISTIC,
    };
    let mut opts = SimulationOptions::noisy(noise.scaled(v.road_scale), seed + 1000);
    if let Ok(fs) = std::env::var("FS") {
        let fs: f64 = fs
            .parse()
            .unwrap_or_else(|_| panic!("FS={fs}: expected Hz"));
        opts.sample_rate_hz = fs;
        // RK4 at 2 kHz or the output rate: an integer multiple of 100 / 200 / 1000 Hz.
        opts.internal_rate_hz = 2000.0_f64.max(fs);
    }
    simulate(&spec, &v.quarter_car, &opts, None).unwrap_or_else(|e| panic!("{e}"))
}

fn accuracy(vehicle: &VehicleConfig, samples: &[DriveSample]) -> f64 {
    let mut pipe = methods::build_pipeline(
        methods::ObserverMethod::default(),
        methods::ClassifierMethod::default(),
        vehicle,
        &MethodSettings::default(),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let mut est: Vec<Estimate> = Vec::with_capacity(samples.len());
    for s in samples {
        if let Some(e) = pipe.push(&s.m) {
            est.push(e);
        }
    }
    pipe.finish(&mut |e| est.push(e));
    let scored = ScoredSample::pair(samples, &est);
    100.0
        * evaluate(&scored, None, &EvaluationOptions::default())
            .overall_accuracy
            .unwrap_or(f64::NAN)
}

fn list<'a>(args: &'a [String], flag: &str, default: &'a str) -> Vec<&'a str> {
    args.iter()
        .position(|a| a == flag)
        .and_then(|i| args.get(i + 1))
        .map_or(default, String::as_str)
        .split(',')
        .filter(|s| !s.is_empty())
        .collect()
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let cars = list(&args, "--cars", "sedan,suv,compact,inove");
    let cals = list(&args, "--cal", "calibration");
    let cal_seeds: Vec<u64> = list(&args, "--cal-seeds", "5")
        .iter()
        .map(|s| s.parse().unwrap_or(5))
        .collect();
    let drives = list(&args, "--drives", "random-iso,speed-step,urban");
    let drive_seeds: Vec<u64> = list(&args, "--drive-seeds", "1")
        .iter()
        .map(|s| s.parse().unwrap_or(1))
        .collect();
    let eval = !args.iter().any(|a| a == "--no-eval");
    let rel = |a: f64, b: f64| 100.0 * (a / b - 1.0);
    let mut diffs = Vec::new();
    for spec in &cars {
        let truth = car(spec);
        let tests: Vec<Drive> = if eval {
            drives
                .iter()
                .flat_map(|d| drive_seeds.iter().map(|&s| sim(&truth, d, s)))
                .collect()
        } else {
            Vec::new()
        };
        for cal_name in &cals {
            for &seed in &cal_seeds {
                let cal = sim(&truth, cal_name, seed);
                let mut blind = cal.samples.clone();
                for s in &mut blind {
                    s.z_r_true_m = None;
                    s.class_true = None;
                }
                let t0 = Instant::now();
                let mut settings = SelfCalibSettings {
                    road_scale: truth.road_scale,
                    ..SelfCalibSettings::default()
                };
                if let Ok(w) = std::env::var("IVW") {
                    settings.iv_weight_window_m = w.parse().unwrap_or(0.0);
                }
                if let Ok(g) = std::env::var("GRID") {
                    settings.iv_grid_m = g.parse().unwrap_or(0.2);
                }
                if let Ok(l) = std::env::var("IV") {
                    let v: Vec<usize> = l.split(',').map(|x| x.parse().unwrap_or(2)).collect();
                    settings.iv_first_lag = v[0];
                    settings.iv_lags = v[1];
                }
                let sc = self_calibrate(&blind, cal.sample_rate_hz, &settings);
                let secs = t0.elapsed().as_secs_f64();
                let tb = identify_quarter_car(&cal.samples, cal.sample_rate_hz);
                let q = &truth.quarter_car;
                let sc = match sc {
                    Ok(sc) => sc,
                    Err(e) => {
                        println!("{spec} cal {cal_name} s{seed}: REFUSED {e}");
                        continue;
                    }
                };
                let p = &sc.params;
                println!(
                    "{spec:<16} cal {cal_name:<11} s{seed}: self m_s {:+5.1}% m_us {:+5.1}%±{:.1} k_s {:+5.1}% k_t {:+5.1}%±{:.1} c {:.0} ({} rows, {:.1} s)",
                    rel(p.m_s_kg, q.m_s_kg),
                    rel(p.m_us_kg, q.m_us_kg),
                    100.0 * sc.m_us.rel_std_err(),
                    rel(p.k_s_n_per_m, q.k_s_n_per_m),
                    rel(p.k_t_n_per_m, q.k_t_n_per_m),
                    100.0 * sc.k_t.rel_std_err(),
                    p.c_nominal_ns_per_m,
                    sc.wheel_rows,
                    secs
                );
                let mk = |params, noise| {
                    let mut v = truth.clone();
                    v.quarter_car = params;
                    v.noise = noise;
                    v.sample_rate_hz = cal.sample_rate_hz;
                    v
                };
                let self_car = mk(sc.params.clone(), sc.noise);
                let truth_car = match &tb {
                    Ok(t) => {
                        let tp = &t.params;
                        println!(
                            "{:<16} {:<15}     truth-based m_us {:+5.1}% k_t {:+5.1}%",
                            "",
                            "",
                            rel(tp.m_us_kg, q.m_us_kg),
                            rel(tp.k_t_n_per_m, q.k_t_n_per_m)
                        );
                        Some(mk(t.params.clone(), t.noise))
                    }
                    Err(e) => {
                        println!("   truth-based fit failed: {e}");
                        None
                    }
                };
                if let (true, Some(tc)) = (eval, truth_car) {
                    let (mut a_self, mut a_truth) = (0.0, 0.0);
                    for d in &tests {
                        a_self += accuracy(&self_car, &d.samples);
                        a_truth += accuracy(&tc, &d.samples);
                    }
                    let k = tests.len() as f64;
                    let (a_self, a_truth) = (a_self / k, a_truth / k);
                    diffs.push(a_self - a_truth);
                    println!(
                        "{:<16} {:<15}     accuracy over {} drives: self {:.2} %, truth-based {:.2} %, diff {:+.2}",
                        "",
                        "",
                        tests.len(),
                        a_self,
                        a_truth,
                        a_self - a_truth
                    );
                }
            }
        }
    }
    if !diffs.is_empty() {
        let worst = diffs.iter().copied().fold(f64::INFINITY, f64::min);
        let mean = diffs.iter().sum::<f64>() / diffs.len() as f64;
        println!(
            "accuracy self − truth-based over {} identifications: mean {mean:+.2}, worst {worst:+.2} points",
            diffs.len()
        );
    }
}
