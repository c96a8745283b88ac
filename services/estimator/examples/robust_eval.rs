//! Development harness for the robust estimator (Kalman observer + spatial classifier).
//!
//! ```text
//! cargo run --release -p roadprof-estimator --example robust_eval -- \
//!     --cal ../shared/datasets/sedan_cal_noise.csv ../shared/datasets/sedan_T4_noise.csv [more.csv]
//!     [--obs-lag 0.25] [--cls-lag 0.25] [--causal] [--welch] [--preset sedan] [--scale-params 1.1]
//! ```
//!
//! Identifies the car from the calibration drive (unless `--preset` is given), runs
//! observer + classifier through `pipeline::Pipeline` on each drive and prints overall accuracy,
//! ±1 class, per-class binary accuracy and Pfa, road NRMSE and samples/s. Simple CSV parsing:
//! the real reader lives in the CLI.

use std::time::Instant;

use roadprof_estimator::drive::{DriveSample, Measurement};
use roadprof_estimator::iso8608::IsoClass;
use roadprof_estimator::kalman::{KalmanObserver, KalmanSettings};
use roadprof_estimator::pipeline::{Estimate, Pipeline};
use roadprof_estimator::qc_identify::identify_quarter_car;
use roadprof_estimator::spatial_classifier::{
    SpatialClassifier, SpatialClassifierSettings, SpatialMode,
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
    .map(|c| idx(c));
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

struct Args {
    cal: Option<String>,
    preset: Option<String>,
    drives: Vec<String>,
    obs_lag: f64,
    cls_lag: f64,
    welch: bool,
    scale_params: f64,
    noise_scale: f64,
}

fn parse_args() -> Args {
    let mut a = Args {
        cal: None,
        preset: None,
        drives: Vec::new(),
        obs_lag: KalmanSettings::default().smoother_lag_s,
        cls_lag: SpatialClassifierSettings::default().lookahead_s,
        welch: false,
        scale_params: 1.0,
        noise_scale: 1.0,
    };
    let mut it = std::env::args().skip(1);
    while let Some(x) = it.next() {
        let mut val = || it.next().unwrap_or_default();
        match x.as_str() {
            "--cal" => a.cal = Some(val()),
            "--preset" => a.preset = Some(val()),
            "--obs-lag" => a.obs_lag = val().parse().unwrap_or(0.0),
            "--cls-lag" => a.cls_lag = val().parse().unwrap_or(0.0),
            "--causal" => {
                a.obs_lag = 0.0;
                a.cls_lag = 0.0;
            }
            "--welch" => a.welch = true,
            "--scale-params" => a.scale_params = val().parse().unwrap_or(1.0),
            "--noise-scale" => a.noise_scale = val().parse().unwrap_or(1.0),
            _ => a.drives.push(x),
        }
    }
    a
}

fn main() {
    let args = parse_args();
    let mut vehicle = if let Some(p) = &args.preset {
        let mut v = VehicleConfig::preset(p).unwrap_or_else(|e| panic!("{e}"));
        v.noise = SensorNoise::REALISTIC.scaled(args.noise_scale);
        v
    } else {
        let cal = args
            .cal
            .as_deref()
            .unwrap_or("../shared/datasets/sedan_cal_noise.csv");
        let samples = read_csv(cal).unwrap_or_else(|e| panic!("{e}"));
        let rate = roadprof_estimator::drive::Drive::rate_from_time(&samples).unwrap_or(200.0);
        let t0 = Instant::now();
        let id = identify_quarter_car(&samples, rate).unwrap_or_else(|e| panic!("{e}"));
        let p = &id.params;
        println!(
            "identified from {cal} in {:.2} s: m_s {:.2} kg, m_us {:.3} kg, k_s {:.0} N/m (tyre eq. {:.0}), k_t {:.0} N/m, c {:.1} N·s/m",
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
        let mut v = VehicleConfig::preset("sedan").unwrap_or_else(|e| panic!("{e}"));
        v.name = "identified".into();
        v.sample_rate_hz = rate;
        v.quarter_car = id.params;
        v.noise = id.noise;
        v
    };
    if args.scale_params != 1.0 {
        let q = &mut vehicle.quarter_car;
        q.m_s_kg *= args.scale_params;
        q.m_us_kg *= args.scale_params;
        q.k_s_n_per_m *= args.scale_params;
        q.k_t_n_per_m /= args.scale_params;
        println!(
            "parameters perturbed: masses and k_s ×{0}, k_t ÷{0}",
            args.scale_params
        );
    }
    let ks = KalmanSettings {
        smoother_lag_s: args.obs_lag,
        ..KalmanSettings::default()
    };
    let cs = SpatialClassifierSettings {
        lookahead_s: args.cls_lag,
        mode: if args.welch {
            SpatialMode::Welch
        } else {
            SpatialMode::SlopeEnergy
        },
        ..SpatialClassifierSettings::default()
    };
    println!(
        "look-ahead: observer {:.3} s + classifier {:.3} s; classifier {:?}",
        args.obs_lag, args.cls_lag, cs.mode
    );
    println!(
        "{:<28} {:>7} {:>7} {:>8} {:>8} {:>8} {:>7} {:>10}  per-class acc/Pfa",
        "drive", "acc%", "±1%", "minAcc%", "maxPfa%", "NRMSE", "resets", "samples/s"
    );
    for path in &args.drives {
        let samples = match read_csv(path) {
            Ok(s) => s,
            Err(e) => {
                println!("{path}: {e}");
                continue;
            }
        };
        let rate = roadprof_estimator::drive::Drive::rate_from_time(&samples).unwrap_or(200.0);
        vehicle.sample_rate_hz = rate;
        let obs = KalmanObserver::new(&vehicle, &ks).unwrap_or_else(|e| panic!("{e}"));
        let cls = SpatialClassifier::new(&cs, rate).unwrap_or_else(|e| panic!("{e}"));
        let mut pipe = Pipeline::new(Box::new(obs), Box::new(cls));
        let mut est: Vec<Estimate> = Vec::with_capacity(samples.len());
        let t0 = Instant::now();
        for s in &samples {
            if let Some(e) = pipe.push(&s.m) {
                est.push(e);
            }
        }
        pipe.finish(&mut |e| est.push(e));
        let secs = t0.elapsed().as_secs_f64();
        let health = pipe.observer().health();
        // Scores.
        let mut n = 0usize;
        let mut right = 0usize;
        let mut within1 = 0usize;
        let mut tp = [0usize; 8];
        let mut fp = [0usize; 8];
        let mut fneg = [0usize; 8];
        let mut present = [false; 8];
        for (s, e) in samples.iter().zip(&est) {
            let Some(truth) = s.class_true else { continue };
            n += 1;
            present[truth.index()] = true;
            let got = e.roughness.class;
            if got == Some(truth) {
                right += 1;
                tp[truth.index()] += 1;
            } else {
                fneg[truth.index()] += 1;
                if let Some(g) = got {
                    fp[g.index()] += 1;
                }
            }
            if let Some(g) = got {
                if (g.index() as i32 - truth.index() as i32).abs() <= 1 {
                    within1 += 1;
                }
            }
        }
        let mut per = String::new();
        let (mut min_acc, mut max_pfa) = (100.0f64, 0.0f64);
        for c in IsoClass::ALL {
            let i = c.index();
            if !present[i] && fp[i] == 0 {
                continue;
            }
            let tn = n - tp[i] - fp[i] - fneg[i];
            let acc = 100.0 * (tp[i] + tn) as f64 / n as f64;
            let neg = n - tp[i] - fneg[i];
            let pfa = if neg > 0 {
                100.0 * fp[i] as f64 / neg as f64
            } else {
                0.0
            };
            min_acc = min_acc.min(acc);
            max_pfa = max_pfa.max(pfa);
            per += &format!(" {c}:{acc:.1}/{pfa:.1}");
        }
        // NRMSE of the road (mean removed) where the truth is known.
        let (mut se, mut ss, mut m_t, mut m_e, mut cnt) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for (s, e) in samples.iter().zip(&est) {
            if let Some(z) = s.z_r_true_m {
                m_t += z;
                m_e += e.road.z_r_hat_m;
                cnt += 1.0;
            }
        }
        if cnt > 0.0 {
            m_t /= cnt;
            m_e /= cnt;
        }
        for (s, e) in samples.iter().zip(&est) {
            if let Some(z) = s.z_r_true_m {
                se += (e.road.z_r_hat_m - m_e - (z - m_t)).powi(2);
                ss += (z - m_t).powi(2);
            }
        }
        let nrmse = if ss > 0.0 { (se / ss).sqrt() } else { f64::NAN };
        if std::env::var("RUNS").is_ok() {
            // Runs of wrong decisions: start time, length, truth, decided.
            let mut run: Option<(f64, usize, char, char)> = None;
            for (s, e) in samples.iter().zip(&est) {
                let Some(truth) = s.class_true else { continue };
                let got = e.roughness.class;
                let wrong = got != Some(truth);
                let g = roadprof_estimator::iso8608::class_letter(got);
                match (&mut run, wrong) {
                    (Some(r), true) if r.3 == g && r.2 == truth.letter() => r.1 += 1,
                    (r, true) => {
                        if let Some(x) = r.take() {
                            println!("  wrong t={:.2} n={} truth {} got {}", x.0, x.1, x.2, x.3);
                        }
                        *r = Some((s.m.t_s, 1, truth.letter(), g));
                    }
                    (r, false) => {
                        if let Some(x) = r.take() {
                            println!("  wrong t={:.2} n={} truth {} got {}", x.0, x.1, x.2, x.3);
                        }
                    }
                }
            }
        }
        let name = std::path::Path::new(path)
            .file_name()
            .map(|s| s.to_string_lossy().to_string())
            .unwrap_or_default();
        println!(
            "{:<28} {:>7.2} {:>7.2} {:>8.2} {:>8.2} {:>8.4} {:>7} {:>10.0} {}",
            name,
            100.0 * right as f64 / n.max(1) as f64,
            100.0 * within1 as f64 / n.max(1) as f64,
            min_acc,
            max_pfa,
            nrmse,
            health.resets,
            samples.len() as f64 / secs,
            per
        );
    }
}
