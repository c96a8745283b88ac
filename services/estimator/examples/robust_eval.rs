//! Development harness for the robust estimator (Kalman observer + spatial classifier).
//!
//! ```text
//! # drive CSVs (recorded, or from `roadprof simulate`), the car identified from a calibration
//! # drive (never from the sidecar):
//! cargo run --release -p roadprof-estimator --example robust_eval -- \
//!     --cal cal.csv drive1.csv drive2.csv ...
//!     [--obs-lag 0.05] [--cls-lag 0.45] [--causal] [--welch] [--perturb mix+|mix-|all+|all-]
//!     [--max-avg 15] [--fa 1]
//! # simulated robustness suite (vehicles × scenarios × seeds × noise × parameter errors):
//! cargo run --release -p roadprof-estimator --example robust_eval -- --suite \
//!     [--vehicles sedan,suv,compact] [--scenarios random-iso,speed-step,urban,highway]
//! ```
//!
//! Runs observer + classifier through `pipeline::Pipeline` and scores with `metrics::evaluate`:
//! overall accuracy, ±1 class, lowest per-class accuracy, highest Pfa, road NRMSE, samples/s.
//! Simple CSV parsing: the real reader lives in the CLI.

use std::time::Instant;

use roadprof_estimator::classify::{SpatialClassifier, SpatialClassifierSettings, SpatialMode};
use roadprof_estimator::drive::{Drive, DriveSample, Measurement};
use roadprof_estimator::identify::identify_quarter_car;
use roadprof_estimator::iso8608::IsoClass;
use roadprof_estimator::metrics::{Evaluation, EvaluationOptions, ScoredSample, evaluate};
use roadprof_estimator::observe::{KalmanObserver, KalmanSettings};
use roadprof_estimator::pipeline::{Estimate, Pipeline};
use roadprof_estimator::sim::{
    GdChoice, ScenarioOptions, SimulationOptions, build_scenario_with, simulate,
};
use roadprof_estimator::vehicle::{SensorNoise, VehicleConfig};

fn read_csv(path: &str) -> Result<Vec<DriveSample>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{path}: {e}"))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().ok_or("empty file")?.split(',').collect();
    let idx = |name: &str| header.iter().position(|h| h.trim() == name);
    let cols = [
        "t_s", "v_mps", "z_s", "z_us", "z_def", "zdd_s", "zdd_us", "f_damper",
    ]
    .map(idx);
    let (zr, cls) = (idx("z_r_true"), idx("class_true"));
    let mut out = Vec::new();
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        let num = |i: Option<usize>| {
            i.and_then(|i| f.get(i))
                .and_then(|s| s.trim().parse::<f64>().ok())
                .unwrap_or(f64::NAN)
        };
        let m = Measurement {
            t_s: num(cols[0]),
            v_mps: num(cols[1]),
            z_s_m: num(cols[2]),
            z_us_m: num(cols[3]),
            z_def_m: num(cols[4]),
            zdd_s_mps2: num(cols[5]),
            zdd_us_mps2: num(cols[6]),
            f_damper_n: num(cols[7]),
        };
        let z = num(zr);
        out.push(DriveSample {
            m,
            z_r_true_m: z.is_finite().then_some(z),
            class_true: cls
                .and_then(|i| f.get(i))
                .and_then(|s| IsoClass::from_letter(s)),
        });
    }
    Ok(out)
}

/// Identifies the car from a calibration drive; `print` shows the fit.
fn identified(base: &VehicleConfig, cal: &[DriveSample], rate: f64, print: bool) -> VehicleConfig {
    let t0 = Instant::now();
    let id = identify_quarter_car(cal, rate).unwrap_or_else(|e| panic!("identify: {e}"));
    if print {
        let p = &id.params;
        println!(
            "identified in {:.2} s: m_s {:.2} kg, m_us {:.3} kg, k_s {:.0} N/m (tyre eq. {:.0}), k_t {:.0} N/m, c {:.1} N·s/m",
            t0.elapsed().as_secs_f64(),
            p.m_s_kg,
            p.m_us_kg,
            p.k_s_n_per_m,
            id.k_s_from_tyre_n_per_m,
            p.k_t_n_per_m,
            p.c_nominal_ns_per_m
        );
        println!(
            "  noise: pos {:.3e} m, acc {:.4} m/s², force {:.3} N; R² sprung {:.5} tyre {:.5} damper {:.5}; residual RMS {:.4} m/s², {:.3e} m, {:.4} m/s",
            id.noise.pos_m,
            id.noise.acc_mps2,
            id.noise.force_n,
            id.sprung_fit.r_squared,
            id.tyre_fit.r_squared,
            id.damper_fit.r_squared,
            id.sprung_fit.residual_rms,
            id.tyre_fit.residual_rms,
            id.damper_fit.residual_rms
        );
    }
    let mut v = base.clone();
    v.name = format!("{} (identified)", base.name);
    v.sample_rate_hz = rate;
    v.quarter_car = id.params;
    v.noise = id.noise;
    v
}

/// Parameter errors: `mix+` = m_s +10 %, m_us −10 %, k_s −10 %, k_t +10 %; `mix-` the opposite;
/// `all+`/`all-` every parameter ±10 %.
fn perturbed(v: &VehicleConfig, how: &str) -> VehicleConfig {
    let mut v = v.clone();
    let q = &mut v.quarter_car;
    let f: [f64; 4] = match how {
        "mix+" => [1.1, 0.9, 0.9, 1.1],
        "mix-" => [0.9, 1.1, 1.1, 0.9],
        "all+" => [1.1; 4],
        "all-" => [0.9; 4],
        _ => [1.0; 4],
    };
    q.m_s_kg *= f[0];
    q.m_us_kg *= f[1];
    q.k_s_n_per_m *= f[2];
    q.k_t_n_per_m *= f[3];
    v
}

struct Run {
    eval: Evaluation,
    samples_per_s: f64,
    resets: u64,
}

fn run(
    vehicle: &VehicleConfig,
    samples: &[DriveSample],
    ks: &KalmanSettings,
    cs: &SpatialClassifierSettings,
) -> Run {
    let obs = KalmanObserver::new(vehicle, ks).unwrap_or_else(|e| panic!("{e}"));
    let cls = SpatialClassifier::new(cs, vehicle.sample_rate_hz).unwrap_or_else(|e| panic!("{e}"));
    let mut pipe = Pipeline::new(Box::new(obs), Box::new(cls));
    let mut est: Vec<Estimate> = Vec::with_capacity(samples.len());
    let t0 = Instant::now();
    for s in samples {
        if let Some(e) = pipe.push(&s.m) {
            est.push(e);
        }
    }
    pipe.finish(&mut |e| est.push(e));
    let secs = t0.elapsed().as_secs_f64();
    let scored = ScoredSample::pair(samples, &est);
    if std::env::var("RUNS").is_ok() {
        print_wrong_runs(&scored);
    }
    Run {
        eval: evaluate(&scored, None, &EvaluationOptions::default()),
        samples_per_s: samples.len() as f64 / secs,
        resets: pipe.observer().health().resets,
    }
}

/// Runs of wrong decisions (start time, samples, truth, decided), for diagnosis.
fn print_wrong_runs(scored: &[ScoredSample]) {
    let letter = roadprof_estimator::iso8608::class_letter;
    let mut run: Option<(f64, usize, char, char)> = None;
    let flush = |r: &mut Option<(f64, usize, char, char)>| {
        if let Some(x) = r.take() {
            println!("  wrong t={:.2} n={} truth {} got {}", x.0, x.1, x.2, x.3);
        }
    };
    for s in scored {
        let Some(truth) = s.class_true else { continue };
        let wrong = s.class_hat != Some(truth);
        let g = letter(s.class_hat);
        match (&mut run, wrong) {
            (Some(r), true) if r.3 == g && r.2 == truth.letter() => r.1 += 1,
            (r, true) => {
                flush(r);
                *r = Some((s.t_s, 1, truth.letter(), g));
            }
            (r, false) => flush(r),
        }
    }
    flush(&mut run);
}

fn pct(x: Option<f64>) -> f64 {
    100.0 * x.unwrap_or(f64::NAN)
}

fn row(name: &str, r: &Run, causal: Option<&Run>) -> String {
    let e = &r.eval;
    let mut per = String::new();
    for c in &e.per_class {
        per += &format!(" {}:{:.1}/{:.1}", c.class, 100.0 * c.accuracy, pct(c.pfa));
    }
    format!(
        "{:<34} {:>7.2} {:>6.2} {:>7.2} {:>7.2} {:>7.3} {:>5} {:>9.0} {:>8}  {}",
        name,
        pct(e.overall_accuracy),
        pct(e.within_one_class),
        pct(e.lowest_class_accuracy.map(|c| c.value)),
        pct(e.highest_pfa.map(|c| c.value)),
        e.road_nrmse.unwrap_or(f64::NAN),
        r.resets,
        r.samples_per_s,
        causal.map_or("-".to_string(), |c| format!(
            "{:.2}",
            pct(c.eval.overall_accuracy)
        )),
        per
    )
}

fn header() {
    println!(
        "{:<34} {:>7} {:>6} {:>7} {:>7} {:>7} {:>5} {:>9} {:>8}  per-class acc/Pfa %",
        "drive", "acc%", "±1%", "minAcc%", "maxPfa%", "NRMSE", "reset", "samples/s", "causal%"
    );
}

fn causal_settings(
    ks: &KalmanSettings,
    cs: &SpatialClassifierSettings,
) -> (KalmanSettings, SpatialClassifierSettings) {
    (
        KalmanSettings {
            smoother_lag_s: 0.0,
            ..ks.clone()
        },
        SpatialClassifierSettings {
            lookahead_s: 0.0,
            ..cs.clone()
        },
    )
}

fn suite(
    ks: &KalmanSettings,
    cs: &SpatialClassifierSettings,
    vehicles: &[String],
    scenarios: &[String],
) {
    let (kc, cc) = causal_settings(ks, cs);
    header();
    let sim = |vehicle: &VehicleConfig, scenario: &str, seed: u64, noise_k: f64, gd: GdChoice| {
        let spec = build_scenario_with(
            scenario,
            vehicle,
            seed,
            &ScenarioOptions {
                gd_choice: gd,
                ..ScenarioOptions::default()
            },
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let opts = SimulationOptions::noisy(SensorNoise::REALISTIC.scaled(noise_k), seed + 1000);
        simulate(&spec, &vehicle.quarter_car, &opts, None).unwrap_or_else(|e| panic!("{e}"))
    };
    let mut worst = (f64::INFINITY, String::new());
    for name in vehicles.iter().map(String::as_str) {
        let truth = VehicleConfig::preset(name).unwrap_or_else(|e| panic!("{e}"));
        for noise_k in [1.0, 2.0] {
            let cal: Drive = sim(&truth, "calibration", 7, noise_k, GdChoice::GeometricMean);
            let ident = identified(&truth, &cal.samples, cal.sample_rate_hz, false);
            let rel = |a: f64, b: f64| 100.0 * (a / b - 1.0);
            println!(
                "{name} noise ×{noise_k}: identified m_s {:+.1} %, m_us {:+.1} %, k_s {:+.1} %, k_t {:+.1} %; noise pos {:.2e} acc {:.3} force {:.2}",
                rel(ident.quarter_car.m_s_kg, truth.quarter_car.m_s_kg),
                rel(ident.quarter_car.m_us_kg, truth.quarter_car.m_us_kg),
                rel(ident.quarter_car.k_s_n_per_m, truth.quarter_car.k_s_n_per_m),
                rel(ident.quarter_car.k_t_n_per_m, truth.quarter_car.k_t_n_per_m),
                ident.noise.pos_m,
                ident.noise.acc_mps2,
                ident.noise.force_n
            );
            let seeds: &[u64] = if noise_k == 1.0 { &[1, 2] } else { &[3] };
            for scenario in scenarios.iter().map(String::as_str) {
                for &seed in seeds {
                    for gd in [GdChoice::GeometricMean, GdChoice::LogUniform] {
                        if gd == GdChoice::LogUniform && seed != seeds[0] {
                            continue;
                        }
                        let drive = sim(&truth, scenario, seed, noise_k, gd);
                        let perturbations: &[&str] =
                            if noise_k == 1.0 && seed == 1 && gd == GdChoice::GeometricMean {
                                &["", "mix+", "mix-", "all+", "all-"]
                            } else {
                                &[""]
                            };
                        for how in perturbations {
                            let v = perturbed(&ident, how);
                            let r = run(&v, &drive.samples, ks, cs);
                            let c = run(&v, &drive.samples, &kc, &cc);
                            let label = format!(
                                "{name} {scenario} s{seed} n×{noise_k}{}{}",
                                if gd == GdChoice::LogUniform {
                                    " logU"
                                } else {
                                    ""
                                },
                                if how.is_empty() {
                                    String::new()
                                } else {
                                    format!(" {how}")
                                }
                            );
                            let acc = pct(r.eval.overall_accuracy);
                            if acc < worst.0 {
                                worst = (acc, label.clone());
                            }
                            println!("{}", row(&label, &r, Some(&c)));
                        }
                    }
                }
            }
        }
    }
    println!("worst: {:.2} % ({})", worst.0, worst.1);
}

fn main() {
    let mut cal = None;
    let mut drives = Vec::new();
    let mut ks = KalmanSettings::default();
    let mut cs = SpatialClassifierSettings::default();
    let mut perturb = String::new();
    let mut do_suite = false;
    let list = |s: &str| s.split(',').map(str::to_string).collect::<Vec<_>>();
    let mut vehicles = list("sedan,suv,compact");
    let mut scenarios = list("random-iso,speed-step,urban,highway");
    let mut it = std::env::args().skip(1);
    while let Some(x) = it.next() {
        let mut val = || it.next().unwrap_or_default();
        match x.as_str() {
            "--cal" => cal = Some(val()),
            "--obs-lag" => ks.smoother_lag_s = val().parse().unwrap_or(0.0),
            "--cls-lag" => cs.lookahead_s = val().parse().unwrap_or(0.0),
            "--causal" => {
                ks.smoother_lag_s = 0.0;
                cs.lookahead_s = 0.0;
            }
            "--welch" => cs.mode = SpatialMode::Welch,
            "--perturb" => perturb = val(),
            "--suite" => do_suite = true,
            "--vehicles" => vehicles = list(&val()),
            "--scenarios" => scenarios = list(&val()),
            "--max-avg" => cs.max_average_m = val().parse().unwrap_or(15.0),
            "--fa" => cs.false_alarms_per_km = val().parse().unwrap_or(1.0),
            _ => drives.push(x),
        }
    }
    println!(
        "look-ahead: observer {:.3} s + classifier {:.3} s = {:.3} s; classifier {:?}",
        ks.smoother_lag_s,
        cs.lookahead_s,
        ks.smoother_lag_s + cs.lookahead_s,
        cs.mode
    );
    if do_suite {
        suite(&ks, &cs, &vehicles, &scenarios);
        return;
    }
    let Some(cal) = cal else {
        eprintln!("robust_eval: --cal CAL.csv DRIVE.csv ... or --suite (see the file's docs)");
        std::process::exit(2);
    };
    let cal_samples = read_csv(&cal).unwrap_or_else(|e| panic!("{e}"));
    let rate = Drive::rate_from_time(&cal_samples).unwrap_or(200.0);
    let mut base = VehicleConfig::preset("sedan").unwrap_or_else(|e| panic!("{e}"));
    base.name = "calibrated".into();
    println!("calibration drive: {cal}");
    let vehicle = perturbed(&identified(&base, &cal_samples, rate, true), &perturb);
    header();
    for path in &drives {
        let samples = match read_csv(path) {
            Ok(s) => s,
            Err(e) => {
                println!("{path}: {e}");
                continue;
            }
        };
        let mut v = vehicle.clone();
        v.sample_rate_hz = Drive::rate_from_time(&samples).unwrap_or(200.0);
        let r = run(&v, &samples, &ks, &cs);
        let name = std::path::Path::new(path)
            .file_name()
            .map(|s| s.to_string_lossy().to_string())
            .unwrap_or_default();
        println!("{}", row(&name, &r, None));
    }
}
