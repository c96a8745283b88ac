//! Offline evaluation of the fused vehicle class against each corner's own class, on many
//! four-corner drives of the built-in tour simulator (the one `roadprof up` drives).
//!
//! ```text
//! cargo run --release -p roadprof-acquisition --example vehicle_fusion_eval -- \
//!     [--drives 12] [--seed 1] [--duration 120] [--vehicle sedan] [--dump DIR]
//! ```
//!
//! Each drive `i` is the tour of seed `seed + i` (classes A–E, 20–100 km/h, realistic noise,
//! 60 s segments: the acquisition defaults; the car's wheelbase), every corner through its own
//! default pipeline (the estimator `replay` builds). Each corner's estimates go into its
//! `preview::CornerEvidence` at its road position (odometer over its estimates; a rear wheel's
//! minus the wheelbase), as `roadprof replay` does, and the vehicle class at every front-left
//! sample is `preview::fused_class` at the front-left odometer, as in replay's `vehicle_class`
//! column. Scores: exact % of each corner against its own true class, of the vehicle against
//! the true class under the front-left wheel (samples without a true class are not scored; a
//! sample without a decision counts as wrong). Also scored: the previous rule (`mean`: the
//! mean of the corners' coordinates within the tolerance, rounded) and the fusion at other
//! read-ahead distances. `--dump DIR` writes per drive the corners' coordinates at each
//! front-left sample (`DIR/drive_SEED.csv`), for looking at the errors.
//!
//! The drive runs in process: no IPC and no CSV round trip, so the corners' figures differ a
//! little from a drive recorded with `tap samples` and replayed.

use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use roadprof_acquisition::sim::{SimSource, TourSettings, kmh};
use roadprof_estimator::IsoClass;
use roadprof_estimator::classify::Odometer;
use roadprof_estimator::drive::DriveSample;
use roadprof_estimator::iso8608::class_coordinate;
use roadprof_estimator::methods::{
    ClassifierMethod, MethodSettings, ObserverMethod, build_pipeline,
};
use roadprof_estimator::pipeline::Estimate;
use roadprof_estimator::preview::{
    CornerEvidence, FUSE_LEAD_M, class_of_coordinate, fuse, fused_class,
};
use roadprof_estimator::vehicle::{SensorNoise, VehicleConfig};
use roadprof_proto::Corner;

/// The fusion tolerance `roadprof replay` and the vehicle service use, m.
const TOLERANCE_M: f64 = 0.5;

/// Exact hits and scored samples.
#[derive(Debug, Clone, Copy, Default)]
struct Score {
    ok: u64,
    n: u64,
}

impl Score {
    fn add(&mut self, hat: Option<IsoClass>, truth: Option<IsoClass>) {
        if let Some(t) = truth {
            self.n += 1;
            self.ok += u64::from(hat == Some(t));
        }
    }
    fn pct(self) -> f64 {
        100.0 * self.ok as f64 / (self.n.max(1)) as f64
    }
}

/// Other read-ahead distances of the fusion scored beside the default, m (0 = the lower median
/// of the corners' classes where they are).
const LEADS_M: [f64; 5] = [0.0, 2.0, 4.0, 8.0, 12.0];

/// One drive's scores: the four corners, the vehicle, the vehicle by the previous rule (the
/// mean coordinate), the vehicle at each of [`LEADS_M`].
struct DriveScore {
    seed: u64,
    corners: [Score; 4],
    vehicle: Score,
    mean: Score,
    leads: [Score; LEADS_M.len()],
}

fn arg<T: std::str::FromStr>(args: &[String], name: &str, default: T) -> T {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

fn run_drive(
    vehicle: &VehicleConfig,
    seed: u64,
    duration_s: f64,
    dump: Option<&str>,
) -> Result<DriveScore, String> {
    let tour = TourSettings {
        segment_s: 60.0,
        classes: vec![
            IsoClass::A,
            IsoClass::B,
            IsoClass::C,
            IsoClass::D,
            IsoClass::E,
        ],
        speed_mps: kmh([20.0, 100.0]),
        seed,
        noise: SensorNoise::REALISTIC,
        // The car's own (2.7 m for the sedan, the acquisition default), as replay uses it.
        wheelbase_m: vehicle.wheelbase_m,
        duration_s,
    };
    let wheelbase_m = tour.wheelbase_m;
    let mut src = SimSource::new(vehicle.clone(), tour, Corner::ALL.to_vec())?;
    let mut pipes = Vec::new();
    for _ in Corner::ALL {
        pipes.push(
            build_pipeline(
                ObserverMethod::default(),
                ClassifierMethod::default(),
                vehicle,
                &MethodSettings::default(),
            )
            .map_err(|e| e.to_string())?,
        );
    }
    // Truth per corner and sample; estimates per corner in sample order.
    let mut truth: [Vec<Option<IsoClass>>; 4] = Default::default();
    let mut estimates: [Vec<Estimate>; 4] = Default::default();
    let mut buf = [DriveSample::default(); 4];
    while src.next(&mut buf)? {
        for (c, s) in buf.iter().enumerate() {
            truth[c].push(s.class_true);
            if let Some(e) = pipes[c].push(&s.m) {
                estimates[c].push(e);
            }
        }
    }
    for (c, p) in pipes.iter_mut().enumerate() {
        p.finish(&mut |e| estimates[c].push(e));
    }
    // Evidence on the road-position axis, as replay builds it.
    let mut evidence: [CornerEvidence; 4] = Default::default();
    let mut fl_x = Vec::new();
    for (c, es) in estimates.iter().enumerate() {
        let mut odo = Odometer::default();
        for e in es {
            let x = odo.advance(e.t_s, e.v_mps);
            if c == 0 {
                fl_x.push(x);
            }
            let road_x = if c < 2 { x } else { x - wheelbase_m };
            evidence[c].push(road_x, e.roughness.gd_n0_m3);
        }
    }
    let mut corners = [Score::default(); 4];
    for c in 0..4 {
        for (e, t) in estimates[c].iter().zip(&truth[c]) {
            corners[c].add(e.roughness.class, *t);
        }
    }
    // Each corner's (road position, class coordinate), for the reference fusion and the dump.
    let raw: Vec<Vec<(f64, f64)>> = (0..4)
        .map(|c| {
            let mut odo = Odometer::default();
            let back = if c < 2 { 0.0 } else { wheelbase_m };
            estimates[c]
                .iter()
                .map(|e| {
                    let x = odo.advance(e.t_s, e.v_mps) - back;
                    let g = e.roughness.gd_n0_m3;
                    let k = if g > 0.0 {
                        class_coordinate(g)
                    } else {
                        f64::NAN
                    };
                    (x, k)
                })
                // As `CornerEvidence::push`: a sample without a Gd(n0) is no evidence.
                .filter(|p| p.1.is_finite())
                .collect()
        })
        .collect();
    let nearest: Vec<Vec<f64>> = fl_x
        .iter()
        .map(|x| raw.iter().map(|r| nearest_coordinate(r, *x)).collect())
        .collect();
    if let Some(dir) = dump {
        // Per front-left sample: road position, true class, each corner's class coordinate
        // nearest that position (NaN without one within the tolerance).
        let mut text = String::from("x,truth,k_fl,k_fr,k_rl,k_rr\n");
        for ((x, t), ks) in fl_x.iter().zip(&truth[0]).zip(&nearest) {
            text.push_str(&format!("{x:.4},{}", t.map_or(-1, |c| c.index() as i64)));
            for k in ks {
                text.push_str(&format!(",{k:.5}"));
            }
            text.push('\n');
        }
        std::fs::write(format!("{dir}/drive_{seed}.csv"), text).map_err(|e| e.to_string())?;
    }
    let mut vehicle_score = Score::default();
    let mut mean_score = Score::default();
    let mut leads = [Score::default(); LEADS_M.len()];
    for ((x, t), ks) in fl_x.iter().zip(&truth[0]).zip(&nearest) {
        vehicle_score.add(fused_class(&evidence, *x, TOLERANCE_M), *t);
        for (s, lead) in leads.iter_mut().zip(LEADS_M) {
            s.add(fuse(&evidence, *x, TOLERANCE_M, lead).map(|f| f.class), *t);
        }
        // The fusion before issue 9 item 3: the mean of the corners' coordinates.
        let (sum, n) = ks
            .iter()
            .filter(|k| k.is_finite())
            .fold((0.0, 0), |(s, n), k| (s + k, n + 1));
        mean_score.add(
            (n > 0)
                .then(|| class_of_coordinate(sum / f64::from(n)))
                .flatten(),
            *t,
        );
    }
    Ok(DriveScore {
        seed,
        corners,
        vehicle: vehicle_score,
        mean: mean_score,
        leads,
    })
}

/// The class coordinate of corner evidence `r` nearest road position `x`, within the
/// tolerance; NaN without one.
fn nearest_coordinate(r: &[(f64, f64)], x: f64) -> f64 {
    let i = r.partition_point(|p| p.0 < x);
    [i.checked_sub(1), Some(i)]
        .into_iter()
        .flatten()
        .filter_map(|j| r.get(j))
        .filter(|p| (p.0 - x).abs() <= TOLERANCE_M)
        .min_by(|a, b| (a.0 - x).abs().total_cmp(&(b.0 - x).abs()))
        .map_or(f64::NAN, |p| p.1)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let drives: u64 = arg(&args, "--drives", 12);
    let seed0: u64 = arg(&args, "--seed", 1);
    let duration_s: f64 = arg(&args, "--duration", 120.0);
    let name: String = arg(&args, "--vehicle", "sedan".to_string());
    let dump: Option<String> = args
        .iter()
        .position(|a| a == "--dump")
        .and_then(|i| args.get(i + 1).cloned());
    let vehicle = match VehicleConfig::preset(&name) {
        Ok(v) => v,
        Err(e) => {
            eprintln!("vehicle preset {name}: {e}");
            std::process::exit(2);
        }
    };
    let bar = ProgressBar::new(drives);
    if let Ok(style) = ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} {eta}") {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_message("drives");
    let started = Instant::now();
    // Drives in parallel on the available cores, results in seed order.
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get()) as u64;
    let mut results: Vec<DriveScore> = Vec::new();
    let mut next = 0;
    while next < drives {
        let batch: Vec<u64> = (next..drives.min(next + threads)).collect();
        next += batch.len() as u64;
        let handles: Vec<_> = batch
            .into_iter()
            .map(|i| {
                let v = vehicle.clone();
                let dump = dump.clone();
                std::thread::spawn(move || run_drive(&v, seed0 + i, duration_s, dump.as_deref()))
            })
            .collect();
        for h in handles {
            match h.join() {
                Ok(Ok(r)) => results.push(r),
                Ok(Err(e)) => {
                    eprintln!("drive failed: {e}");
                    std::process::exit(1);
                }
                Err(_) => {
                    eprintln!("drive panicked");
                    std::process::exit(1);
                }
            }
            bar.inc(1);
        }
    }
    bar.finish_and_clear();
    println!(
        "{drives} four-corner tour drives of {duration_s} s ({name}, classes A-E, 20-100 km/h, realistic noise), exact % against the true class:"
    );
    println!(
        "{:>6} {:>7} {:>7} {:>7} {:>7} {:>7} {:>8} {:>7} {:>7}",
        "seed", "FL", "FR", "RL", "RR", "best", "vehicle", "margin", "mean"
    );
    let (mut sum_best, mut sum_vehicle, mut sum_mean, mut wins) = (0.0, 0.0, 0.0, 0);
    let mut total = [Score::default(); 5];
    for r in &results {
        let p = r.corners.map(Score::pct);
        let best = p.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let v = r.vehicle.pct();
        sum_best += best;
        sum_vehicle += v;
        sum_mean += r.mean.pct();
        wins += u32::from(v > best);
        for (t, s) in total.iter_mut().zip(r.corners.iter().chain([&r.vehicle])) {
            t.ok += s.ok;
            t.n += s.n;
        }
        println!(
            "{:>6} {:>7.2} {:>7.2} {:>7.2} {:>7.2} {:>7.2} {:>8.2} {:>+7.2} {:>7.2}",
            r.seed,
            p[0],
            p[1],
            p[2],
            p[3],
            best,
            v,
            v - best,
            r.mean.pct()
        );
    }
    let n = results.len().max(1) as f64;
    println!(
        "{:>6} {:>7.2} {:>7.2} {:>7.2} {:>7.2} {:>7.2} {:>8.2} {:>+7.2} {:>7.2}",
        "all",
        total[0].pct(),
        total[1].pct(),
        total[2].pct(),
        total[3].pct(),
        sum_best / n,
        sum_vehicle / n,
        (sum_vehicle - sum_best) / n,
        sum_mean / n
    );
    let mut lead_line = format!(
        "vehicle (mean over drives) by read-ahead: {FUSE_LEAD_M} m (default) {:.2}",
        sum_vehicle / n
    );
    for (j, lead) in LEADS_M.iter().enumerate() {
        let m = results.iter().map(|r| r.leads[j].pct()).sum::<f64>() / n;
        lead_line.push_str(&format!(", {lead} m {m:.2}"));
    }
    println!("{lead_line}");
    println!(
        "(`all`: corner columns pooled over all drives, the others the mean over drives; best: each drive's best corner; mean: the vehicle by the previous rule, the mean of the corners' coordinates; vehicle above its drive's best corner in {wins} of {} drives; {:.1} s)",
        results.len(),
        started.elapsed().as_secs_f64()
    );
}
