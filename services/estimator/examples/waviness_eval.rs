//! Waviness and short-event evaluation of the default method (Kalman observer + spatial
//! classifier) on simulated drives whose ISO roads have waviness w ≠ 2.
//!
//! ```text
//! cargo run --release -p roadprof-estimator --example waviness_eval -- \
//!     [--vehicles sedan,suv,compact] [--scenarios random-iso,urban,highway] [--seeds 1,2]
//!     [--w 1.5,1.8,2.0,2.3,2.5] [--gd centre|logu] [--events PER_KM] [--prior-sd SD]
//!     [--w-window M] [--fixed-w]
//! ```
//!
//! Each car is identified from its own simulated calibration drive (never given the truth
//! parameters). Per waviness: exact accuracy, ±1 class, median and 90th percentile of
//! |log4(Ĝd/Gd)| on decided samples, mean and RMS of ŵ − w, and for drives with events the
//! share of events reported within 3 m and the reports that match no event.

use roadprof_estimator::classify::{SpatialClassifier, SpatialClassifierSettings};
use roadprof_estimator::drive::DriveSample;
use roadprof_estimator::identify::identify_quarter_car;
use roadprof_estimator::metrics::{EvaluationOptions, ScoredSample, evaluate};
use roadprof_estimator::observe::{KalmanObserver, KalmanSettings};
use roadprof_estimator::pipeline::{Estimate, Pipeline};
use roadprof_estimator::sim::{
    GdChoice, RoadPiece, RoadSpec, ScenarioOptions, SimulationOptions, build_scenario_with,
    simulate,
};
use roadprof_estimator::vehicle::{SensorNoise, VehicleConfig};

/// Truth (Gd(n0), w) per driven distance, from the road spec's pieces.
fn truth_at(spec: &RoadSpec, x: f64) -> Option<(f64, f64)> {
    let mut start = 0.0;
    for p in &spec.pieces {
        let len = p.length_m() * spec.length_scale;
        if x < start + len {
            return match *p {
                RoadPiece::Iso {
                    gd_n0_m3, waviness, ..
                } => Some((gd_n0_m3, waviness)),
                _ => None,
            };
        }
        start += len;
    }
    None
}

#[derive(Default)]
struct Acc {
    scored: u64,
    right: u64,
    within: u64,
    log_err: Vec<f64>,
    w_err: Vec<f64>,
    events_true: u64,
    events_found: u64,
    reports: u64,
    reports_false: u64,
    depth_err: Vec<f64>,
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn identified(truth: &VehicleConfig, seed: u64) -> VehicleConfig {
    let spec = build_scenario_with("calibration", truth, seed, &ScenarioOptions::default())
        .unwrap_or_else(|e| panic!("{e}"));
    let opts = SimulationOptions::noisy(SensorNoise::REALISTIC, seed + 1000);
    let cal = simulate(&spec, &truth.quarter_car, &opts, None).unwrap_or_else(|e| panic!("{e}"));
    let id =
        identify_quarter_car(&cal.samples, cal.sample_rate_hz).unwrap_or_else(|e| panic!("{e}"));
    let mut v = truth.clone();
    v.sample_rate_hz = cal.sample_rate_hz;
    v.quarter_car = id.params;
    v.noise = id.noise;
    v
}

fn main() {
    let list = |s: &str| s.split(',').map(str::to_string).collect::<Vec<_>>();
    let mut vehicles = list("sedan,suv,compact");
    let mut scenarios = list("random-iso,urban,highway");
    let mut seeds: Vec<u64> = vec![1, 2];
    let mut ws: Vec<f64> = vec![1.5, 1.8, 2.0, 2.3, 2.5];
    let mut gd = GdChoice::GeometricMean;
    let mut events_per_km = 0.0;
    let mut cs = SpatialClassifierSettings::default();
    let ks = KalmanSettings::default();
    let mut it = std::env::args().skip(1);
    while let Some(x) = it.next() {
        let mut val = || it.next().unwrap_or_default();
        match x.as_str() {
            "--vehicles" => vehicles = list(&val()),
            "--scenarios" => scenarios = list(&val()),
            "--seeds" => seeds = val().split(',').filter_map(|s| s.parse().ok()).collect(),
            "--w" => ws = val().split(',').filter_map(|s| s.parse().ok()).collect(),
            "--gd" => {
                gd = if val() == "logu" {
                    GdChoice::LogUniform
                } else {
                    GdChoice::GeometricMean
                }
            }
            "--events" => events_per_km = val().parse().unwrap_or(0.0),
            "--prior-sd" => cs.waviness_prior_sd = val().parse().unwrap_or(0.3),
            "--w-window" => cs.waviness_window_m = val().parse().unwrap_or(200.0),
            "--max-avg" => cs.max_average_m = val().parse().unwrap_or(50.0),
            "--band-lo" => cs.band_cycles_per_m.0 = val().parse().unwrap_or(1.0 / 32.0),
            "--fixed-w" => cs.waviness_prior_sd = 0.0,
            "--no-events" => {
                cs.event_max_m = 0.0;
                cs.hump_max_m = 0.0;
            }
            other => panic!("unknown argument {other}"),
        }
    }
    println!(
        "vehicles {vehicles:?} scenarios {scenarios:?} seeds {seeds:?} Gd {gd:?} events/km {events_per_km} prior sd {} w window {} m",
        cs.waviness_prior_sd, cs.waviness_window_m
    );
    println!(
        "{:>5} {:>7} {:>7} {:>9} {:>9} {:>8} {:>8} {:>9} {:>8} {:>9}",
        "w",
        "acc%",
        "±1%",
        "med|l4|",
        "p90|l4|",
        "w bias",
        "w rms",
        "events%",
        "false",
        "med|dh|mm"
    );
    let cars: Vec<(VehicleConfig, VehicleConfig)> = vehicles
        .iter()
        .map(|name| {
            let truth = VehicleConfig::preset(name).unwrap_or_else(|e| panic!("{e}"));
            let id = identified(&truth, 7);
            (truth, id)
        })
        .collect();
    for &w in &ws {
        let mut acc = Acc::default();
        for (truth, ident) in &cars {
            for scenario in &scenarios {
                for &seed in &seeds {
                    let opts = ScenarioOptions {
                        gd_choice: gd,
                        waviness_range: (w, w),
                        events_per_km,
                    };
                    let spec = build_scenario_with(scenario, truth, seed, &opts)
                        .unwrap_or_else(|e| panic!("{e}"));
                    let sim = SimulationOptions::noisy(SensorNoise::REALISTIC, seed + 1000);
                    let drive = simulate(&spec, &truth.quarter_car, &sim, None)
                        .unwrap_or_else(|e| panic!("{e}"));
                    let Some(road) = spec.road.spatial.as_ref() else {
                        continue;
                    };
                    let cls_settings = SpatialClassifierSettings {
                        road_scale: truth.road_scale,
                        ..cs.clone()
                    };
                    let obs = KalmanObserver::new(ident, &ks).unwrap_or_else(|e| panic!("{e}"));
                    let cls = SpatialClassifier::new(&cls_settings, drive.sample_rate_hz)
                        .unwrap_or_else(|e| panic!("{e}"));
                    let mut pipe = Pipeline::new(Box::new(obs), Box::new(cls));
                    let mut est: Vec<Estimate> = Vec::with_capacity(drive.samples.len());
                    for s in &drive.samples {
                        if let Some(e) = pipe.push(&s.m) {
                            est.push(e);
                        }
                    }
                    pipe.finish(&mut |e| est.push(e));
                    score(&mut acc, road, &drive.samples, &est, drive.sample_rate_hz);
                }
            }
        }
        let pct = |a: u64, b: u64| 100.0 * a as f64 / b.max(1) as f64;
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        let rms = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt();
        let (wb, wr) = (mean(&acc.w_err), rms(&acc.w_err));
        println!(
            "{:>5.2} {:>7.2} {:>7.2} {:>9.3} {:>9.3} {:>+8.3} {:>8.3} {:>9.1} {:>8} {:>9.1}",
            w,
            pct(acc.right, acc.scored),
            pct(acc.within, acc.scored),
            quantile(&mut acc.log_err, 0.5),
            quantile(&mut acc.log_err, 0.9),
            wb,
            wr,
            pct(acc.events_found, acc.events_true),
            acc.reports_false,
            1e3 * quantile(&mut acc.depth_err, 0.5),
        );
        let _ = acc.reports;
    }
}

fn score(acc: &mut Acc, road: &RoadSpec, samples: &[DriveSample], est: &[Estimate], fs: f64) {
    let scored = ScoredSample::pair(samples, est);
    let ev = evaluate(&scored, None, &EvaluationOptions::default());
    let n = ev.scored_samples;
    acc.scored += n;
    acc.right += (ev.overall_accuracy.unwrap_or(0.0) * n as f64).round() as u64;
    acc.within += (ev.within_one_class.unwrap_or(0.0) * n as f64).round() as u64;
    // Distance by the speed column (the classifier integrates the same way).
    let mut x = 0.0;
    let mut reported: Vec<(f64, f64)> = Vec::new();
    for (k, (s, e)) in samples.iter().zip(est).enumerate() {
        if k > 0 {
            x += s.m.v_mps.abs() / fs;
        }
        let r = &e.roughness;
        if let Some(evt) = r.event {
            reported.push((evt.distance_m, evt.height_m));
            if std::env::var("EVENTS").is_ok() {
                println!(
                    "  event {:?} at {:.1} m (sample x {:.1}, t {:.1}) h {:.4} len {:.2} truth {:?} gd {:.2e}",
                    evt.kind,
                    evt.distance_m,
                    x,
                    s.m.t_s,
                    evt.height_m,
                    evt.length_m,
                    s.class_true,
                    r.gd_n0_m3
                );
            }
        }
        if s.class_true.is_none() || r.class.is_none() || r.gd_n0_m3 <= 0.0 {
            continue;
        }
        if let Some((gd, w)) = truth_at(road, x) {
            acc.log_err.push((r.gd_n0_m3 / gd).log(4.0).abs());
            if r.waviness > 0.0 {
                acc.w_err.push(r.waviness - w);
            }
        }
    }
    let scale = road.length_scale;
    for e in &road.events {
        acc.events_true += 1;
        if std::env::var("EVENTS").is_ok() {
            println!(
                "  true {:?} at {:.1} len {:.2} h {:.3} class {:?}",
                e.kind,
                e.at_m * scale,
                e.length_m,
                e.height_m,
                truth_at(road, e.at_m * scale)
                    .map(|t| roadprof_estimator::iso8608::IsoClass::classify_gd(t.0))
            );
        }
        let at = e.at_m * scale;
        if let Some(&(_, h)) = reported
            .iter()
            .find(|(d, _)| (d - at).abs() < 3.0 * scale.max(0.2))
        {
            acc.events_found += 1;
            acc.depth_err
                .push((h - e.height_m * road.height_scale).abs());
        }
    }
    for &(d, _) in &reported {
        acc.reports += 1;
        if !road
            .events
            .iter()
            .any(|e| (e.at_m * scale - d).abs() < 3.0 * scale.max(0.2))
        {
            acc.reports_false += 1;
        }
    }
}
