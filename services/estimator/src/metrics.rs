//! Scoring of a drive as in the paper's Section IV (Figs. 14–17, Table III): per-class binary
//! confusion counts, sensitivity P_c, false-alarm rate P_fa, accuracy degree, the ROC points,
//! plus overall, distance-weighted and ±1-class accuracy, road NRMSE and θ convergence time.
//!
//! # Conventions
//! - Only samples with a true class are *scored* (`class_true == None`: non-ISO road or standing
//!   still). A scored sample without a decision (`class_hat == None`) is wrong: a false negative
//!   of its true class, a negative for every other class, and counted in the confusion matrix's
//!   extra "-" column.
//! - Per class c (one-vs-rest over the scored samples, Fig. 14): TP = true c & decided c,
//!   FN = true c & not decided c, FP = not true c & decided c, TN = the rest.
//!   Accuracy degree (Table III) = (TP + TN)/scored, P_c = TP/(TP + FN), P_fa = FP/(FP + TN);
//!   P_c / P_fa are `None` when their denominator is 0. Classes are listed (A→H) when present in
//!   the truth or in the decisions of scored samples.
//! - Overall accuracy is time-based (fraction of scored samples right, as the paper's "247 of
//!   260 s"); distance accuracy weights each scored sample by |v|·Δt with Δt = t_{i+1} − t_i
//!   (the last sample reuses the previous interval; non-finite or negative Δt, non-finite v
//!   count 0), as the paper's "868 of 1,042 m".
//! - Road NRMSE = RMS(ẑ_r − z_r)/RMS(z_r) over samples with a finite true road and
//!   `t_s − t_first >= nrmse_skip_s` (t_first = first sample's time), all samples (scored or
//!   not); `None` without truth or with RMS(z_r) = 0.
//! - θ convergence: with θ_f the last row of the history and band = tolerance·max(‖θ_f‖_∞,
//!   1e-12), the time stamp (drive clock) of the first row after which every row stays within
//!   the band in every component; a row with a non-finite value or a different length counts as
//!   outside. `None` without history or with a non-finite final θ.

use serde::Serialize;

use crate::iso8608::IsoClass;

/// Column labels of [`Evaluation::confusion`]: the estimated classes A–H and "-" (undecided).
pub const CONFUSION_COLUMNS: [char; 9] = ['A', 'B', 'C', 'D', 'E', 'F', 'G', 'H', '-'];

/// One sample of a drive to be scored.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ScoredSample {
    /// Time, s.
    pub t_s: f64,
    /// Speed, m/s.
    pub v_mps: f64,
    /// True class; `None` = not scored.
    pub class_true: Option<IsoClass>,
    /// Decided class; `None` = undecided.
    pub class_hat: Option<IsoClass>,
    /// True road height, m, where known.
    pub z_r_true_m: Option<f64>,
    /// Estimated road height, m.
    pub z_r_hat_m: f64,
}

impl ScoredSample {
    /// A drive's sample paired with the estimate of that sample.
    pub fn of(sample: &crate::drive::DriveSample, estimate: &crate::pipeline::Estimate) -> Self {
        ScoredSample {
            t_s: sample.m.t_s,
            v_mps: sample.m.v_mps,
            class_true: sample.class_true,
            class_hat: estimate.roughness.class,
            z_r_true_m: sample.z_r_true_m,
            z_r_hat_m: estimate.road.z_r_hat_m,
        }
    }

    /// Every sample of a drive paired with its estimate (one estimate per sample, in order).
    pub fn pair(
        samples: &[crate::drive::DriveSample],
        estimates: &[crate::pipeline::Estimate],
    ) -> Vec<Self> {
        samples
            .iter()
            .zip(estimates)
            .map(|(s, e)| ScoredSample::of(s, e))
            .collect()
    }
}

/// The observer's adaptive parameters over time: `values[i]` is θ at `times_s[i]` (one row per
/// time, all rows the same length). Rows beyond the shorter of the two vectors are ignored.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ThetaHistory {
    /// Time stamps, s (drive clock), increasing.
    pub times_s: Vec<f64>,
    /// θ at each time stamp.
    pub values: Vec<Vec<f64>>,
}

impl ThetaHistory {
    /// Appends θ at `t_s`.
    pub fn push(&mut self, t_s: f64, theta: &[f64]) {
        self.times_s.push(t_s);
        self.values.push(theta.to_vec());
    }
}

/// Options of [`evaluate`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EvaluationOptions {
    /// Start-up time left out of the road NRMSE, s (≥ 0; non-finite or negative counts as 0).
    pub nrmse_skip_s: f64,
    /// Relative band of the θ convergence time (> 0; otherwise the default 0.05 is used).
    pub convergence_tolerance: f64,
}

impl Default for EvaluationOptions {
    fn default() -> Self {
        EvaluationOptions {
            nrmse_skip_s: 5.0,
            convergence_tolerance: 0.05,
        }
    }
}

/// One-vs-rest figures of one class.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ClassMetrics {
    /// The class.
    pub class: IsoClass,
    /// Scored samples whose true class is this one.
    pub support_samples: u64,
    /// True positives.
    pub tp: u64,
    /// False positives (type I errors).
    pub fp: u64,
    /// False negatives (type II errors, undecided included).
    pub fn_: u64,
    /// True negatives.
    pub tn: u64,
    /// Accuracy degree (TP + TN)/scored, 0–1.
    pub accuracy: f64,
    /// Sensitivity P_c = TP/(TP + FN), 0–1; `None` if the class never occurs.
    pub pc: Option<f64>,
    /// False-alarm rate P_fa = FP/(FP + TN), 0–1; `None` if every scored sample is this class.
    pub pfa: Option<f64>,
}

/// A point of the ROC space (Fig. 15).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RocPoint {
    /// The class.
    pub class: IsoClass,
    /// False-alarm rate, 0–1 (x axis).
    pub pfa: f64,
    /// Probability of correct classification, 0–1 (y axis).
    pub pc: f64,
}

/// A figure attributed to one class.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ClassValue {
    /// The class.
    pub class: IsoClass,
    /// The figure, 0–1.
    pub value: f64,
}

/// Everything [`evaluate`] measures. Fractions are 0–1; `None` where undefined.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Evaluation {
    /// Samples given.
    pub total_samples: u64,
    /// Samples with a true class.
    pub scored_samples: u64,
    /// Scored samples without a decision.
    pub undecided_samples: u64,
    /// Per-class figures, A→H, for classes present in truth or decisions.
    pub per_class: Vec<ClassMetrics>,
    /// Counts, rows = true class A–H, columns = [`CONFUSION_COLUMNS`] (A–H, undecided).
    pub confusion: [[u64; 9]; 8],
    /// Fraction of scored samples decided right (time-based).
    pub overall_accuracy: Option<f64>,
    /// Fraction of the scored distance decided right.
    pub distance_accuracy: Option<f64>,
    /// Distance covered by scored samples, m.
    pub scored_distance_m: f64,
    /// Fraction of scored samples decided within one class of the truth (undecided = wrong).
    pub within_one_class: Option<f64>,
    /// RMS(ẑ_r − z_r)/RMS(z_r) after the start-up skip.
    pub road_nrmse: Option<f64>,
    /// Time after which θ stays within the tolerance band of its final value, s.
    pub theta_convergence_s: Option<f64>,
    /// The lowest accuracy degree among classes present in the truth.
    pub lowest_class_accuracy: Option<ClassValue>,
    /// The highest false-alarm rate among classes present in the truth.
    pub highest_pfa: Option<ClassValue>,
    /// (P_fa, P_c) of each class where both are defined.
    pub roc: Vec<RocPoint>,
}

fn ratio(num: f64, den: f64) -> Option<f64> {
    (den > 0.0).then(|| num / den)
}

/// Scores `samples` (in time order) and, optionally, the observer's θ history.
pub fn evaluate(
    samples: &[ScoredSample],
    theta_history: Option<&ThetaHistory>,
    options: &EvaluationOptions,
) -> Evaluation {
    let mut confusion = [[0u64; 9]; 8];
    let (mut scored, mut undecided, mut right, mut within_one) = (0u64, 0u64, 0u64, 0u64);
    let (mut dist_total, mut dist_right) = (0.0, 0.0);
    for (i, s) in samples.iter().enumerate() {
        let Some(truth) = s.class_true else { continue };
        scored += 1;
        let col = s.class_hat.map_or(8, IsoClass::index);
        confusion[truth.index()][col] += 1;
        let ok = s.class_hat == Some(truth);
        if s.class_hat.is_none() {
            undecided += 1;
        }
        if ok {
            right += 1;
        }
        if s.class_hat
            .is_some_and(|h| h.index().abs_diff(truth.index()) <= 1)
        {
            within_one += 1;
        }
        let d = distance_weight(samples, i);
        dist_total += d;
        if ok {
            dist_right += d;
        }
    }

    let mut per_class = Vec::new();
    for class in IsoClass::ALL {
        let k = class.index();
        let support: u64 = confusion[k].iter().sum();
        let predicted: u64 = confusion.iter().map(|row| row[k]).sum();
        if support == 0 && predicted == 0 {
            continue;
        }
        let tp = confusion[k][k];
        let fn_ = support - tp;
        let fp = predicted - tp;
        let tn = scored - tp - fn_ - fp;
        per_class.push(ClassMetrics {
            class,
            support_samples: support,
            tp,
            fp,
            fn_,
            tn,
            accuracy: ratio((tp + tn) as f64, scored as f64).unwrap_or(0.0),
            pc: ratio(tp as f64, (tp + fn_) as f64),
            pfa: ratio(fp as f64, (fp + tn) as f64),
        });
    }

    let mut lowest_class_accuracy: Option<ClassValue> = None;
    let mut highest_pfa: Option<ClassValue> = None;
    for m in per_class.iter().filter(|m| m.support_samples > 0) {
        if lowest_class_accuracy.is_none_or(|l| m.accuracy < l.value) {
            lowest_class_accuracy = Some(ClassValue {
                class: m.class,
                value: m.accuracy,
            });
        }
        if let Some(pfa) = m.pfa
            && highest_pfa.is_none_or(|h| pfa > h.value)
        {
            highest_pfa = Some(ClassValue {
                class: m.class,
                value: pfa,
            });
        }
    }
    let roc = per_class
        .iter()
        .filter_map(|m| {
            Some(RocPoint {
                class: m.class,
                pfa: m.pfa?,
                pc: m.pc?,
            })
        })
        .collect();

    Evaluation {
        total_samples: samples.len() as u64,
        scored_samples: scored,
        undecided_samples: undecided,
        per_class,
        confusion,
        overall_accuracy: ratio(right as f64, scored as f64),
        distance_accuracy: ratio(dist_right, dist_total),
        scored_distance_m: dist_total,
        within_one_class: ratio(within_one as f64, scored as f64),
        road_nrmse: road_nrmse(samples, options.nrmse_skip_s),
        theta_convergence_s: theta_history
            .and_then(|h| theta_convergence_s(h, options.convergence_tolerance)),
        lowest_class_accuracy,
        highest_pfa,
        roc,
    }
}

/// |v|·Δt of sample `i`, m (see the module docs).
fn distance_weight(samples: &[ScoredSample], i: usize) -> f64 {
    let dt = if i + 1 < samples.len() {
        samples[i + 1].t_s - samples[i].t_s
    } else if i >= 1 {
        samples[i].t_s - samples[i - 1].t_s
    } else {
        0.0
    };
    let v = samples[i].v_mps.abs();
    if dt.is_finite() && dt > 0.0 && v.is_finite() {
        v * dt
    } else {
        0.0
    }
}

fn road_nrmse(samples: &[ScoredSample], skip_s: f64) -> Option<f64> {
    let skip = if skip_s.is_finite() {
        skip_s.max(0.0)
    } else {
        0.0
    };
    let t0 = samples.iter().map(|s| s.t_s).find(|t| t.is_finite())?;
    let (mut err2, mut true2, mut n) = (0.0, 0.0, 0u64);
    for s in samples {
        let Some(z) = s.z_r_true_m else { continue };
        if !(z.is_finite() && s.z_r_hat_m.is_finite() && s.t_s - t0 >= skip) {
            continue;
        }
        err2 += (s.z_r_hat_m - z).powi(2);
        true2 += z * z;
        n += 1;
    }
    // The sample count cancels in the ratio of the two RMS values.
    (n > 0 && true2 > 0.0)
        .then(|| (err2 / true2).sqrt())
        .filter(|x| x.is_finite())
}

fn theta_convergence_s(h: &ThetaHistory, tolerance: f64) -> Option<f64> {
    let tol = if tolerance.is_finite() && tolerance > 0.0 {
        tolerance
    } else {
        EvaluationOptions::default().convergence_tolerance
    };
    let rows = h.times_s.len().min(h.values.len());
    let last = h.values.get(rows.checked_sub(1)?)?;
    if last.is_empty() || last.iter().any(|x| !x.is_finite()) {
        return None;
    }
    let norm = last.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let band = tol * norm.max(1e-12);
    let outside = |row: &Vec<f64>| {
        row.len() != last.len()
            || row.iter().zip(last).any(|(x, f)| {
                let d = (x - f).abs();
                d.is_nan() || d > band
            })
    };
    let first_inside = match h.values[..rows].iter().rposition(outside) {
        Some(i) => i + 1,
        None => 0,
    };
    h.times_s
        .get(first_inside)
        .copied()
        .filter(|t| t.is_finite())
}

fn pct(x: Option<f64>) -> String {
    x.map_or("-".to_string(), |v| format!("{:.1}", 100.0 * v))
}

/// A fixed-width text report: per-class rows, the confusion matrix, the overall figures.
pub fn format_table(e: &Evaluation) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<5} {:>8} {:>8} {:>8} {:>8} {:>8} {:>9} {:>7} {:>7}",
        "class", "support", "TP", "FP", "FN", "TN", "accuracy%", "Pc%", "Pfa%"
    );
    for m in &e.per_class {
        let _ = writeln!(
            s,
            "{:<5} {:>8} {:>8} {:>8} {:>8} {:>8} {:>9} {:>7} {:>7}",
            m.class.letter(),
            m.support_samples,
            m.tp,
            m.fp,
            m.fn_,
            m.tn,
            pct(Some(m.accuracy)),
            pct(m.pc),
            pct(m.pfa)
        );
    }
    let _ = writeln!(s);
    let _ = writeln!(
        s,
        "confusion (rows: true class, columns: estimated; - = undecided)"
    );
    let _ = write!(s, "{:<5}", "");
    for c in CONFUSION_COLUMNS {
        let _ = write!(s, " {c:>7}");
    }
    let _ = writeln!(s);
    for (k, row) in e.confusion.iter().enumerate() {
        let letter = IsoClass::from_index(k).map_or('?', IsoClass::letter);
        let _ = write!(s, "{letter:<5}");
        for n in row {
            let _ = write!(s, " {n:>7}");
        }
        let _ = writeln!(s);
    }
    let _ = writeln!(s);
    let _ = writeln!(
        s,
        "scored samples     {:>8} of {} ({} undecided)",
        e.scored_samples, e.total_samples, e.undecided_samples
    );
    let _ = writeln!(
        s,
        "overall accuracy   {:>8} % (time)",
        pct(e.overall_accuracy)
    );
    let _ = writeln!(
        s,
        "distance accuracy  {:>8} % of {:.1} m",
        pct(e.distance_accuracy),
        e.scored_distance_m
    );
    let _ = writeln!(s, "within one class   {:>8} %", pct(e.within_one_class));
    let by_class = |c: Option<ClassValue>| {
        c.map_or("-".to_string(), |c| {
            format!("{:.1} % ({})", 100.0 * c.value, c.class)
        })
    };
    let _ = writeln!(
        s,
        "lowest accuracy    {:>8}",
        by_class(e.lowest_class_accuracy)
    );
    let _ = writeln!(s, "highest Pfa        {:>8}", by_class(e.highest_pfa));
    let _ = writeln!(s, "road NRMSE         {:>8} %", pct(e.road_nrmse));
    let _ = writeln!(
        s,
        "theta convergence  {:>8} s",
        e.theta_convergence_s
            .map_or("-".to_string(), |t| format!("{t:.2}"))
    );
    s
}

/// Share of the scored samples of `drive` whose class `out` has right: [`evaluate`]'s overall
/// accuracy (0 when nothing is scored), for the crate's tests of whole pipelines.
#[cfg(test)]
pub(crate) fn overall_accuracy(
    drive: &[crate::drive::DriveSample],
    out: &[crate::pipeline::Estimate],
) -> f64 {
    let scored: Vec<ScoredSample> = drive
        .iter()
        .zip(out)
        .map(|(s, e)| ScoredSample::of(s, e))
        .collect();
    evaluate(&scored, None, &EvaluationOptions::default())
        .overall_accuracy
        .unwrap_or(0.0)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use IsoClass::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    /// t = 0..9 s; truth A A A A B B B B B -, decisions A A B - B B A B B C; v = 1 m/s for the
    /// A part, 2 m/s for the B part, 5 m/s for the unscored last sample.
    fn example() -> Vec<ScoredSample> {
        let truth = [
            Some(A),
            Some(A),
            Some(A),
            Some(A),
            Some(B),
            Some(B),
            Some(B),
            Some(B),
            Some(B),
            None,
        ];
        let hat = [
            Some(A),
            Some(A),
            Some(B),
            None,
            Some(B),
            Some(B),
            Some(A),
            Some(B),
            Some(B),
            Some(C),
        ];
        let v = [1.0, 1.0, 1.0, 1.0, 2.0, 2.0, 2.0, 2.0, 2.0, 5.0];
        (0..10)
            .map(|i| ScoredSample {
                t_s: i as f64,
                v_mps: v[i],
                class_true: truth[i],
                class_hat: hat[i],
                z_r_true_m: None,
                z_r_hat_m: 0.0,
            })
            .collect()
    }

    #[test]
    fn hand_computed_classification_metrics() {
        let e = evaluate(&example(), None, &EvaluationOptions::default());
        assert_eq!(
            (e.total_samples, e.scored_samples, e.undecided_samples),
            (10, 9, 1)
        );
        // C is decided only on an unscored sample: not listed.
        assert_eq!(e.per_class.len(), 2);
        let a = e.per_class[0];
        assert_eq!(a.class, A);
        assert_eq!(
            (a.support_samples, a.tp, a.fp, a.fn_, a.tn),
            (4, 2, 1, 2, 4)
        );
        assert!(close(a.accuracy, 6.0 / 9.0));
        assert!(close(a.pc.unwrap(), 0.5));
        assert!(close(a.pfa.unwrap(), 0.2));
        let b = e.per_class[1];
        assert_eq!(b.class, B);
        assert_eq!(
            (b.support_samples, b.tp, b.fp, b.fn_, b.tn),
            (5, 4, 1, 1, 3)
        );
        assert!(close(b.accuracy, 7.0 / 9.0));
        assert!(close(b.pc.unwrap(), 0.8));
        assert!(close(b.pfa.unwrap(), 0.25));
        // Confusion: A row = 2 A, 1 B, 1 undecided; B row = 1 A, 4 B.
        assert_eq!(e.confusion[0], [2, 1, 0, 0, 0, 0, 0, 0, 1]);
        assert_eq!(e.confusion[1], [1, 4, 0, 0, 0, 0, 0, 0, 0]);
        assert!(e.confusion[2..].iter().all(|r| r.iter().all(|&n| n == 0)));
        assert!(close(e.overall_accuracy.unwrap(), 6.0 / 9.0));
        // The undecided sample is wrong; the two neighbours' confusions are within one.
        assert!(close(e.within_one_class.unwrap(), 8.0 / 9.0));
        // Distance: scored weights 4 × 1 m + 5 × 2 m = 14 m, right 2 × 1 + 4 × 2 = 10 m.
        assert!(close(e.scored_distance_m, 14.0));
        assert!(close(e.distance_accuracy.unwrap(), 10.0 / 14.0));
        assert_eq!(e.lowest_class_accuracy.unwrap().class, A);
        assert!(close(e.lowest_class_accuracy.unwrap().value, 6.0 / 9.0));
        assert_eq!(e.highest_pfa.unwrap().class, B);
        assert!(close(e.highest_pfa.unwrap().value, 0.25));
        assert_eq!(e.roc.len(), 2);
        assert!(close(e.roc[0].pfa, 0.2) && close(e.roc[0].pc, 0.5));
        assert!(close(e.roc[1].pfa, 0.25) && close(e.roc[1].pc, 0.8));
        assert_eq!(e.road_nrmse, None);
        assert_eq!(e.theta_convergence_s, None);
    }

    #[test]
    fn uneven_time_steps_weight_distance() {
        // Δt = 1, 3, then the last reuses 3: weights 1·v0, 3·v1, 3·v2.
        let mut s = vec![ScoredSample::default(); 3];
        for (i, (t, v, hat)) in [(0.0, 2.0, Some(C)), (1.0, 1.0, None), (4.0, 4.0, Some(C))]
            .into_iter()
            .enumerate()
        {
            s[i] = ScoredSample {
                t_s: t,
                v_mps: v,
                class_true: Some(C),
                class_hat: hat,
                ..Default::default()
            };
        }
        let e = evaluate(&s, None, &EvaluationOptions::default());
        assert!(close(e.scored_distance_m, 2.0 + 3.0 + 12.0));
        assert!(close(e.distance_accuracy.unwrap(), 14.0 / 17.0));
        assert!(close(e.overall_accuracy.unwrap(), 2.0 / 3.0));
        // Only class C, always true: P_fa undefined, so no ROC point and no highest P_fa.
        assert_eq!(e.per_class[0].pfa, None);
        assert!(e.roc.is_empty());
        assert_eq!(e.highest_pfa, None);
        assert!(close(e.per_class[0].pc.unwrap(), 2.0 / 3.0));
    }

    #[test]
    fn road_nrmse_by_hand_and_perfect_estimate() {
        let mk = |t: f64, z: f64, zh: f64| ScoredSample {
            t_s: t,
            z_r_true_m: Some(z),
            z_r_hat_m: zh,
            ..Default::default()
        };
        let s = vec![
            mk(0.0, 1.0, 1.5),
            mk(1.0, -1.0, -1.0),
            mk(2.0, 1.0, 1.0),
            mk(3.0, -1.0, -1.0),
        ];
        let no_skip = EvaluationOptions {
            nrmse_skip_s: 0.0,
            ..Default::default()
        };
        // RMS error sqrt(0.25/4) = 0.25, RMS truth 1.
        assert!(close(
            evaluate(&s, None, &no_skip).road_nrmse.unwrap(),
            0.25
        ));
        let skip_one = EvaluationOptions {
            nrmse_skip_s: 1.0,
            ..Default::default()
        };
        assert!(close(
            evaluate(&s, None, &skip_one).road_nrmse.unwrap(),
            0.0
        ));
        let perfect: Vec<ScoredSample> = (0..100)
            .map(|i| {
                let z = (i as f64 * 0.3).sin() * 0.01;
                mk(i as f64 * 0.1 + 3.0, z, z)
            })
            .collect();
        // The skip is counted from the first sample (t = 3 s here).
        assert_eq!(
            evaluate(&perfect, None, &EvaluationOptions::default()).road_nrmse,
            Some(0.0)
        );
        let mut no_truth = perfect.clone();
        no_truth.iter_mut().for_each(|s| s.z_r_true_m = None);
        assert_eq!(evaluate(&no_truth, None, &no_skip).road_nrmse, None);
        let mut flat = perfect.clone();
        flat.iter_mut().for_each(|s| s.z_r_true_m = Some(0.0));
        assert_eq!(evaluate(&flat, None, &no_skip).road_nrmse, None);
    }

    #[test]
    fn theta_convergence_by_hand() {
        let mut h = ThetaHistory::default();
        for (t, row) in [
            (0.0, [0.0, 0.0]),
            (1.0, [2.0, 1.0]),
            (2.0, [1.2, 0.99]),
            (3.0, [1.01, 1.0]),
            (4.0, [1.0, 1.02]),
            (5.0, [1.0, 1.0]),
        ] {
            h.push(t, &row);
        }
        let opts = EvaluationOptions::default();
        // Band 0.05 · max(|1|, |1|): rows 0–2 are outside, row 3 on stays inside.
        assert_eq!(
            evaluate(&[], Some(&h), &opts).theta_convergence_s,
            Some(3.0)
        );
        let tight = EvaluationOptions {
            convergence_tolerance: 0.015,
            ..opts
        };
        assert_eq!(
            evaluate(&[], Some(&h), &tight).theta_convergence_s,
            Some(5.0)
        );
        let loose = EvaluationOptions {
            convergence_tolerance: 10.0,
            ..opts
        };
        assert_eq!(
            evaluate(&[], Some(&h), &loose).theta_convergence_s,
            Some(0.0)
        );
        // A NaN row counts as outside; a NaN final θ gives no answer.
        h.values[4][0] = f64::NAN;
        assert_eq!(
            evaluate(&[], Some(&h), &opts).theta_convergence_s,
            Some(5.0)
        );
        h.values[5][1] = f64::NAN;
        assert_eq!(evaluate(&[], Some(&h), &opts).theta_convergence_s, None);
        assert_eq!(
            evaluate(&[], Some(&ThetaHistory::default()), &opts).theta_convergence_s,
            None
        );
    }

    #[test]
    fn empty_and_degenerate_inputs_do_not_panic() {
        let e = evaluate(&[], None, &EvaluationOptions::default());
        assert_eq!(e.scored_samples, 0);
        assert!(e.per_class.is_empty());
        assert_eq!(e.overall_accuracy, None);
        assert_eq!(e.distance_accuracy, None);
        assert_eq!(e.lowest_class_accuracy, None);
        let table = format_table(&e);
        assert!(table.contains("overall accuracy"), "{table}");
        // All undecided, NaN times and speeds.
        let s: Vec<ScoredSample> = (0..5)
            .map(|_| ScoredSample {
                t_s: f64::NAN,
                v_mps: f64::NAN,
                class_true: Some(H),
                class_hat: None,
                z_r_true_m: Some(f64::NAN),
                z_r_hat_m: f64::INFINITY,
            })
            .collect();
        let bad_opts = EvaluationOptions {
            nrmse_skip_s: f64::NAN,
            convergence_tolerance: -1.0,
        };
        let e = evaluate(&s, None, &bad_opts);
        assert_eq!(e.overall_accuracy, Some(0.0));
        assert_eq!(e.undecided_samples, 5);
        assert_eq!(e.confusion[7][8], 5);
        assert_eq!(e.distance_accuracy, None);
        assert_eq!(e.road_nrmse, None);
        assert_eq!(e.per_class[0].pc, Some(0.0));
    }

    #[test]
    fn table_shows_rows_matrix_and_totals() {
        let t = format_table(&evaluate(&example(), None, &EvaluationOptions::default()));
        eprintln!("{t}");
        let lines: Vec<&str> = t.lines().collect();
        assert!(lines[0].starts_with("class") && lines[0].contains("Pfa%"));
        assert!(
            lines[1].starts_with("A ") && lines[1].contains("66.7") && lines[1].contains("20.0")
        );
        assert!(
            lines[2].starts_with("B ") && lines[2].contains("80.0") && lines[2].contains("25.0")
        );
        let a_row = lines
            .iter()
            .find(|l| l.starts_with("A    ") && l.ends_with(" 1"))
            .unwrap();
        assert_eq!(
            a_row.split_whitespace().collect::<Vec<_>>(),
            ["A", "2", "1", "0", "0", "0", "0", "0", "0", "1"]
        );
        assert!(t.contains("71.4 % of 14.0 m"), "{t}");
        assert!(t.contains("88.9 %"), "{t}");
        // Same input, same bytes.
        assert_eq!(
            t,
            format_table(&evaluate(&example(), None, &EvaluationOptions::default()))
        );
    }
}
