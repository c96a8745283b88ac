//! Running a method over a drive in memory and scoring it (evaluate, compare, demo).

use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;

use anyhow::{Result, anyhow};
use roadprof_estimator::drive::Drive;
use roadprof_estimator::methods::{self, MethodSettings};
use roadprof_estimator::metrics::{
    self, Evaluation, EvaluationOptions, ScoredSample, ThetaHistory,
};
use roadprof_estimator::pipeline::{Estimate, ObserverHealth};
use roadprof_estimator::vehicle::VehicleConfig;
use serde::Serialize;

use crate::csv_io::ReadStats;

/// What a count of [`ObserverHealth::moving_stops`] is called in the command's reports.
pub const MOVING_STOPS: &str = "stops left out of the body accelerometer's bias because the car moved there (a speed channel reading zero while driving?)";

/// One method run over one drive.
pub struct Run {
    /// Observer name.
    pub observer: String,
    /// Classifier name.
    pub classifier: String,
    /// One estimate per input sample, in order.
    pub estimates: Vec<Estimate>,
    /// Adaptive parameters over time (paper observer), possibly decimated.
    pub theta: Option<ThetaHistory>,
    /// Scores.
    pub evaluation: Evaluation,
    /// Throughput of the estimator alone (no CSV), samples/s.
    pub samples_per_s: f64,
    /// Look-ahead of the method, s.
    pub lag_s: f64,
    /// Observer health counters.
    pub health: ObserverHealth,
    /// The wheel (m_us kg, k_t N/m) the observer used at the end of the drive (the online
    /// refit's, see `observer.kalman.wheel_refit`), and the calibrated one; `None` for an
    /// observer without a physical model.
    pub wheel: Option<((f64, f64), (f64, f64))>,
    /// The body accelerometer's bias the observer read off the stops and took off the channel,
    /// m/s² (`None` for an observer that does not estimate it).
    pub body_accel_bias_mps2: Option<f64>,
}

/// Runs `observer`/`classifier` over `drive` and scores it against the drive's truth.
pub fn run(
    drive: &Drive,
    vehicle: &VehicleConfig,
    observer: methods::ObserverMethod,
    classifier: methods::ClassifierMethod,
    settings: &MethodSettings,
    keep_theta: bool,
) -> Result<Run> {
    let mut pipeline = methods::build_pipeline(observer, classifier, vehicle, settings)
        .map_err(|e| anyhow!("{e}"))?;
    let n = drive.samples.len();
    let mut estimates = Vec::with_capacity(n);
    // θ is recorded at most ~20 000 times so long drives stay small in memory and in the plots.
    let theta_every = n.div_ceil(20_000).max(1);
    let mut theta = ThetaHistory::default();
    let bar = crate::progress(n as u64, observer.name());
    let started = Instant::now();
    for (k, s) in drive.samples.iter().enumerate() {
        if let Some(e) = pipeline.push(&s.m) {
            estimates.push(e);
        }
        if keep_theta && k.is_multiple_of(theta_every) {
            let p = pipeline.observer().parameters();
            if !p.is_empty() {
                theta.times_s.push(s.m.t_s);
                theta.values.push(p.to_vec());
            }
        }
        if k.is_multiple_of(16384) {
            bar.set_position(k as u64);
        }
    }
    pipeline.finish(&mut |e| estimates.push(e));
    let secs = started.elapsed().as_secs_f64();
    bar.finish_and_clear();
    let scored = ScoredSample::pair(&drive.samples, &estimates);
    let theta = (!theta.times_s.is_empty()).then_some(theta);
    let evaluation = metrics::evaluate(&scored, theta.as_ref(), &EvaluationOptions::default());
    Ok(Run {
        observer: observer.to_string(),
        classifier: classifier.to_string(),
        evaluation,
        theta,
        samples_per_s: n as f64 / secs.max(1e-9),
        lag_s: pipeline.lag_samples() as f64 / drive.sample_rate_hz,
        health: pipeline.observer().health(),
        wheel: pipeline.observer().wheel().map(|w| {
            let q = &vehicle.quarter_car;
            (w, (q.m_us_kg, q.k_t_n_per_m))
        }),
        body_accel_bias_mps2: pipeline.observer().body_accel_bias_mps2(),
        estimates,
    })
}

impl Run {
    /// The human-readable result.
    pub fn summary_text(&self, drive: &Path, stats: ReadStats) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "drive {}: {} samples ({} with missing values)\nmethod: observer {} / classifier {}; look-ahead {:.3} s; {:.0} samples/s; observer resets {}",
            drive.display(),
            stats.rows,
            stats.missing_rows,
            self.observer,
            self.classifier,
            self.lag_s,
            self.samples_per_s,
            self.health.resets,
        );
        if let Some(((m_us, k_t), (m_cal, k_cal))) = self.wheel {
            let _ = writeln!(
                s,
                "wheel at the end: m_us {m_us:.3} kg ({:+.1} % of calibrated), k_t {k_t:.0} N/m ({:+.1} %); online refits {} taken over, {} blocks refused, {} restored after a reset",
                100.0 * (m_us / m_cal - 1.0),
                100.0 * (k_t / k_cal - 1.0),
                self.health.wheel_refits,
                self.health.wheel_refits_refused,
                self.health.wheel_refit_resets,
            );
        }
        if let Some(b) = self.body_accel_bias_mps2.filter(|b| *b != 0.0) {
            let _ = writeln!(
                s,
                "body accelerometer bias read off the stops and taken off: {b:+.4} m/s²"
            );
        }
        if self.health.moving_stops > 0 {
            let _ = writeln!(s, "{MOVING_STOPS}: {}", self.health.moving_stops);
        }
        s.push_str(&metrics::format_table(&self.evaluation));
        s
    }

    /// The machine-readable result.
    pub fn summary_json(&self, drive: &Path, stats: ReadStats) -> serde_json::Value {
        serde_json::json!({
            "drive": drive.display().to_string(),
            "rows": stats.rows,
            "missing_rows": stats.missing_rows,
            "observer": self.observer,
            "classifier": self.classifier,
            "look_ahead_s": self.lag_s,
            "samples_per_s": self.samples_per_s,
            "observer_resets": self.health.resets,
            "body_accel_bias_mps2": self.body_accel_bias_mps2,
            "moving_stops": self.health.moving_stops,
            "wheel": self.wheel.map(|((m_us, k_t), (m_cal, k_cal))| serde_json::json!({
                "m_us_kg": m_us,
                "k_t_n_per_m": k_t,
                "calibrated_m_us_kg": m_cal,
                "calibrated_k_t_n_per_m": k_cal,
                "refits": self.health.wheel_refits,
                "refused_blocks": self.health.wheel_refits_refused,
                "restored": self.health.wheel_refit_resets,
            })),
            "metrics": self.evaluation,
        })
    }
}

/// One row of `evaluate --compare`.
#[derive(Debug, Clone, Serialize)]
pub struct ComparisonRow {
    /// Observer name.
    pub observer: String,
    /// Classifier name.
    pub classifier: String,
    /// Look-ahead, s.
    pub look_ahead_s: f64,
    /// Overall (time-based) accuracy, 0–1.
    pub overall_accuracy: Option<f64>,
    /// Within ±1 class, 0–1.
    pub within_one_class: Option<f64>,
    /// Lowest per-class binary accuracy, 0–1.
    pub lowest_class_accuracy: Option<f64>,
    /// Highest per-class false-alarm rate, 0–1.
    pub highest_pfa: Option<f64>,
    /// Road NRMSE.
    pub road_nrmse: Option<f64>,
    /// Estimator throughput, samples/s.
    pub samples_per_s: f64,
    /// Observer resets.
    pub observer_resets: u64,
}

/// Every observer × classifier on one drive.
pub fn compare(
    drive: &Drive,
    vehicle: &VehicleConfig,
    settings: &MethodSettings,
) -> Result<Vec<ComparisonRow>> {
    let mut rows = Vec::new();
    for observer in methods::ObserverMethod::ALL {
        for classifier in methods::ClassifierMethod::ALL {
            let r = run(drive, vehicle, observer, classifier, settings, false)?;
            rows.push(row(&r, ""));
        }
    }
    // The default method without any look-ahead: strictly causal figures.
    let mut causal = settings.clone();
    causal.observer.kalman.smoother_lag_s = 0.0;
    causal.classifier.spatial.lookahead_s = 0.0;
    let r = run(
        drive,
        vehicle,
        methods::ObserverMethod::default(),
        methods::ClassifierMethod::default(),
        &causal,
        false,
    )?;
    rows.push(row(&r, " (causal)"));
    Ok(rows)
}

fn row(r: &Run, variant: &str) -> ComparisonRow {
    let e = &r.evaluation;
    ComparisonRow {
        observer: r.observer.clone(),
        classifier: format!("{}{variant}", r.classifier),
        look_ahead_s: r.lag_s,
        overall_accuracy: e.overall_accuracy,
        within_one_class: e.within_one_class,
        lowest_class_accuracy: e.lowest_class_accuracy.as_ref().map(|c| c.value),
        highest_pfa: e.highest_pfa.as_ref().map(|c| c.value),
        road_nrmse: e.road_nrmse,
        samples_per_s: r.samples_per_s,
        observer_resets: r.health.resets,
    }
}

/// The comparison as a fixed-width table.
pub fn format_comparison(rows: &[ComparisonRow]) -> String {
    let pct = |v: Option<f64>| v.map_or("    -".to_string(), |v| format!("{:5.1}", v * 100.0));
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<8} {:<19} {:>6} {:>8} {:>6} {:>9} {:>8} {:>7} {:>12} {:>6}",
        "observer",
        "classifier",
        "lag s",
        "overall%",
        "±1 %",
        "min cls%",
        "max Pfa%",
        "NRMSE",
        "samples/s",
        "resets"
    );
    for r in rows {
        let _ = writeln!(
            s,
            "{:<8} {:<19} {:>6.2} {:>8} {:>6} {:>9} {:>8} {:>7} {:>12.0} {:>6}",
            r.observer,
            r.classifier,
            r.look_ahead_s,
            pct(r.overall_accuracy),
            pct(r.within_one_class),
            pct(r.lowest_class_accuracy),
            pct(r.highest_pfa),
            r.road_nrmse.map_or("-".to_string(), |v| format!("{v:.3}")),
            r.samples_per_s,
            r.observer_resets
        );
    }
    s
}
