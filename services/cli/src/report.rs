//! `evaluate --report DIR`: SVG figures like the paper's (Figs. 8c, 10a, 11, 13a, 13b, 15, 17).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use roadprof_estimator::IsoClass;
use roadprof_estimator::drive::Drive;
use roadprof_estimator::iso8608::class_coordinate;

use crate::evaluate::Run;
use crate::svg::{Band, Chart, Series, Style, heatmap};

/// Writes every figure into `dir`; returns the files written.
pub fn write_report(dir: &Path, drive: &Drive, run: &Run) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let method = format!("{}/{}", run.observer, run.classifier);
    let mut files = Vec::new();
    let mut put = |name: &str, svg: String| -> Result<()> {
        let path = dir.join(name);
        std::fs::write(&path, svg).with_context(|| format!("cannot write {}", path.display()))?;
        files.push(path);
        Ok(())
    };
    let mm = |v: f64| v * 1e3;

    // Fig. 10a: road estimate vs truth, whole drive and a zoom into each class.
    let truth: Vec<(f64, f64)> = drive
        .samples
        .iter()
        .map(|s| (s.m.t_s, s.z_r_true_m.map_or(f64::NAN, mm)))
        .collect();
    let estimate: Vec<(f64, f64)> = run
        .estimates
        .iter()
        .map(|e| (e.t_s, mm(e.road.z_r_hat_m)))
        .collect();
    let mut road = Chart::new(
        format!("Road profile: estimate vs truth ({method})"),
        "time [s]",
        "z_r [mm]",
    );
    road.series
        .push(Series::new("true road", truth.clone(), 0, Style::Line));
    road.series
        .push(Series::new("estimate", estimate.clone(), 1, Style::Line));
    put("road.svg", road.to_svg())?;
    for class in IsoClass::ALL {
        if let Some((a, b)) = zoom_window(drive, class, 2.0) {
            let pick =
                |pts: &[(f64, f64)]| -> Vec<(f64, f64)> { pts[a..b.min(pts.len())].to_vec() };
            let mut zoom = Chart::new(
                format!("Road profile on class {class} (zoom)"),
                "time [s]",
                "z_r [mm]",
            );
            zoom.size = (600.0, 300.0);
            zoom.series
                .push(Series::new("true road", pick(&truth), 0, Style::Line));
            zoom.series
                .push(Series::new("estimate", pick(&estimate), 1, Style::Line));
            put(&format!("road_zoom_{class}.svg"), zoom.to_svg())?;
        }
    }

    // Fig. 8c: θ trajectories.
    if let Some(theta) = &run.theta {
        let n = theta.values.first().map_or(0, Vec::len);
        let mut chart = Chart::new("Adaptive parameters θ(k)", "time [s]", "θ");
        for i in 0..n {
            let pts = theta
                .times_s
                .iter()
                .zip(&theta.values)
                .map(|(&t, v)| (t, v.get(i).copied().unwrap_or(f64::NAN)))
                .collect();
            chart
                .series
                .push(Series::new(format!("θ{i}"), pts, i, Style::Line));
        }
        put("theta.svg", chart.to_svg())?;
    }

    // Fig. 11: frequency estimate.
    let mut freq = Chart::new("Estimated road frequency (eq. 20)", "time [s]", "f [Hz]");
    freq.series.push(Series::new(
        "f estimate",
        run.estimates
            .iter()
            .map(|e| {
                (
                    e.t_s,
                    if e.roughness.freq_hz > 0.0 {
                        e.roughness.freq_hz
                    } else {
                        f64::NAN
                    },
                )
            })
            .collect(),
        0,
        Style::Line,
    ));
    put("frequency.svg", freq.to_svg())?;

    // Fig. 13a: roughness track over the class bands, as the class coordinate log4(Gd/16e-6).
    let mut rough = Chart::new(
        "Roughness Gd(n0) over the ISO 8608 class bands",
        "time [s]",
        "ISO class",
    );
    rough.y_range = Some((-0.5, 7.5));
    for class in IsoClass::ALL {
        let k = class.index() as f64;
        rough.bands.push(Band {
            y0: k - 0.5,
            y1: k + 0.5,
            label: format!("{class}"),
        });
    }
    rough.y_tick_labels = IsoClass::ALL
        .iter()
        .map(|c| (c.index() as f64, format!("{c}")))
        .collect();
    rough.series.push(Series::new(
        "Gd(n0) estimate",
        run.estimates
            .iter()
            .map(|e| {
                let g = e.roughness.gd_n0_m3;
                (
                    e.t_s,
                    if g > 0.0 {
                        class_coordinate(g).clamp(-1.0, 8.0)
                    } else {
                        f64::NAN
                    },
                )
            })
            .collect(),
        1,
        Style::Line,
    ));
    let true_class = Series::new(
        "true class",
        drive
            .samples
            .iter()
            .map(|s| (s.m.t_s, s.class_true.map_or(f64::NAN, |c| c.index() as f64)))
            .collect(),
        0,
        Style::Step,
    );
    rough.series.push(true_class.clone());
    put("roughness.svg", rough.to_svg())?;

    // Fig. 13b: class timeline vs truth.
    let mut classes = Chart::new("Classification outcome vs truth", "time [s]", "ISO class");
    classes.y_range = Some((-0.5, 7.5));
    classes.y_tick_labels = rough.y_tick_labels.clone();
    classes.series.push(true_class);
    let mut est = Series::new(
        "estimated class",
        run.estimates
            .iter()
            .map(|e| {
                (
                    e.t_s,
                    e.roughness.class.map_or(f64::NAN, |c| c.index() as f64),
                )
            })
            .collect(),
        1,
        Style::Step,
    );
    est.width = 2.0;
    classes.series.push(est);
    put("classes.svg", classes.to_svg())?;

    // Fig. 17: confusion matrix over the classes present.
    let eval = &run.evaluation;
    let present: Vec<usize> = (0..8)
        .filter(|&i| eval.confusion[i].iter().any(|&c| c > 0))
        .collect();
    if !present.is_empty() {
        let cols: Vec<usize> = (0..9)
            .filter(|&j| j == 8 || present.contains(&j) || eval.confusion.iter().any(|r| r[j] > 0))
            .collect();
        let row_labels: Vec<String> = present.iter().map(|&i| class_name(i)).collect();
        let col_labels: Vec<String> = cols.iter().map(|&j| class_name(j)).collect();
        let cells: Vec<Vec<u64>> = present
            .iter()
            .map(|&i| cols.iter().map(|&j| eval.confusion[i][j]).collect())
            .collect();
        put(
            "confusion.svg",
            heatmap(
                &format!("Confusion matrix ({method}), % of each true class"),
                &row_labels,
                &col_labels,
                &cells,
            ),
        )?;
    }

    // Fig. 15: ROC points.
    let mut roc = Chart::new(
        "ROC space: one point per class",
        "false-alarm rate Pfa",
        "probability of correct classification Pc",
    );
    roc.size = (560.0, 460.0);
    roc.x_range = Some((0.0, 1.0));
    roc.y_range = Some((0.0, 1.0));
    roc.series.push(Series::new(
        "random",
        vec![(0.0, 0.0), (1.0, 1.0)],
        7,
        Style::Line,
    ));
    for (i, p) in eval.roc.iter().enumerate() {
        roc.series.push(Series::new(
            format!("{}", p.class),
            vec![(p.pfa, p.pc)],
            i,
            Style::Points,
        ));
    }
    put("roc.svg", roc.to_svg())?;
    Ok(files)
}

fn class_name(i: usize) -> String {
    IsoClass::from_index(i).map_or("-".to_string(), |c| c.to_string())
}

/// Sample range of a `seconds`-long window in the middle of the longest stretch of `class`.
fn zoom_window(drive: &Drive, class: IsoClass, seconds: f64) -> Option<(usize, usize)> {
    let mut best: Option<(usize, usize)> = None;
    let mut start = None;
    for (k, s) in drive.samples.iter().enumerate() {
        let here = s.class_true == Some(class);
        match (here, start) {
            (true, None) => start = Some(k),
            (false, Some(a)) => {
                if best.is_none_or(|(x, y)| k - a > y - x) {
                    best = Some((a, k));
                }
                start = None;
            }
            _ => {}
        }
    }
    if let Some(a) = start {
        let k = drive.samples.len();
        if best.is_none_or(|(x, y)| k - a > y - x) {
            best = Some((a, k));
        }
    }
    let (a, b) = best?;
    let half = ((seconds * drive.sample_rate_hz) as usize / 2).max(1);
    let mid = (a + b) / 2;
    Some((mid.saturating_sub(half).max(a), (mid + half).min(b)))
}
