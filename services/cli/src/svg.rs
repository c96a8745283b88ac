//! Minimal SVG charts for evaluation reports: line/step series, scatter points, horizontal bands
//! and a heat-map table. Hand-written so the output is small, deterministic (same data ⇒ same
//! bytes) and needs no fonts at build time (the viewer renders the text).

use std::fmt::Write;

/// Colours of successive series.
pub const PALETTE: [&str; 8] = [
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf",
];

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Style {
    /// Straight segments between points.
    Line,
    /// Horizontal then vertical (class timelines).
    Step,
    /// Dots only.
    Points,
}

/// One data series.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend text.
    pub label: String,
    /// Points (x, y); non-finite points break the line.
    pub points: Vec<(f64, f64)>,
    /// Stroke colour.
    pub color: String,
    /// Drawing style.
    pub style: Style,
    /// Stroke width, px.
    pub width: f64,
}

impl Series {
    /// A series with the palette colour `index`.
    pub fn new(
        label: impl Into<String>,
        points: Vec<(f64, f64)>,
        index: usize,
        style: Style,
    ) -> Self {
        Series {
            label: label.into(),
            points,
            color: PALETTE[index % PALETTE.len()].to_string(),
            style,
            width: 1.2,
        }
    }
}

/// A shaded horizontal band (e.g. an ISO class range), labelled at the right edge.
#[derive(Debug, Clone)]
pub struct Band {
    /// Lower y.
    pub y0: f64,
    /// Upper y.
    pub y1: f64,
    /// Label.
    pub label: String,
}

/// An x–y chart.
#[derive(Debug, Clone)]
pub struct Chart {
    /// Title.
    pub title: String,
    /// X axis label.
    pub x_label: String,
    /// Y axis label.
    pub y_label: String,
    /// Series.
    pub series: Vec<Series>,
    /// Bands behind the series.
    pub bands: Vec<Band>,
    /// Fixed y range, else from the data.
    pub y_range: Option<(f64, f64)>,
    /// Fixed x range, else from the data.
    pub x_range: Option<(f64, f64)>,
    /// Text for y tick values instead of numbers (value, label), e.g. class letters.
    pub y_tick_labels: Vec<(f64, String)>,
    /// Size, px.
    pub size: (f64, f64),
}

const MARGIN_L: f64 = 70.0;
const MARGIN_R: f64 = 150.0;
const MARGIN_T: f64 = 36.0;
const MARGIN_B: f64 = 48.0;

impl Chart {
    /// An empty chart.
    pub fn new(
        title: impl Into<String>,
        x_label: impl Into<String>,
        y_label: impl Into<String>,
    ) -> Self {
        Chart {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            series: Vec::new(),
            bands: Vec::new(),
            y_range: None,
            x_range: None,
            y_tick_labels: Vec::new(),
            size: (900.0, 360.0),
        }
    }

    fn data_range(&self, pick: impl Fn(&(f64, f64)) -> f64) -> (f64, f64) {
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        for s in &self.series {
            for p in &s.points {
                let v = pick(p);
                if v.is_finite() {
                    lo = lo.min(v);
                    hi = hi.max(v);
                }
            }
        }
        if !lo.is_finite() {
            return (0.0, 1.0);
        }
        if hi - lo < 1e-300 {
            let pad = if lo == 0.0 { 1.0 } else { lo.abs() * 0.1 };
            return (lo - pad, hi + pad);
        }
        (lo, hi)
    }

    /// Renders the chart as an SVG document.
    pub fn to_svg(&self) -> String {
        let (w, h) = self.size;
        let (x0, x1) = self.x_range.unwrap_or_else(|| self.data_range(|p| p.0));
        let (y0, y1) = self.y_range.unwrap_or_else(|| {
            let (lo, hi) = self.data_range(|p| p.1);
            let pad = (hi - lo) * 0.05;
            (lo - pad, hi + pad)
        });
        let pw = w - MARGIN_L - MARGIN_R;
        let ph = h - MARGIN_T - MARGIN_B;
        let sx = |x: f64| MARGIN_L + (x - x0) / (x1 - x0) * pw;
        let sy = |y: f64| MARGIN_T + (1.0 - (y - y0) / (y1 - y0)) * ph;
        let mut s = String::with_capacity(64 * 1024);
        let _ = writeln!(
            s,
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="DejaVu Sans, Arial, sans-serif" font-size="12">"#
        );
        let _ = writeln!(s, r#"<rect width="{w}" height="{h}" fill="white"/>"#);
        let _ = writeln!(
            s,
            r#"<text x="{}" y="20" font-size="15" text-anchor="middle">{}</text>"#,
            w / 2.0,
            escape(&self.title)
        );
        let _ = writeln!(
            s,
            r#"<clipPath id="plot"><rect x="{MARGIN_L}" y="{MARGIN_T}" width="{pw}" height="{ph}"/></clipPath>"#
        );
        for (i, band) in self.bands.iter().enumerate() {
            let (a, b) = (sy(band.y1.min(y1)), sy(band.y0.max(y0)));
            if b <= a {
                continue;
            }
            let fill = if i % 2 == 0 { "#f0f0f0" } else { "#e0e8f0" };
            let _ = writeln!(
                s,
                r#"<rect x="{MARGIN_L}" y="{a:.2}" width="{pw}" height="{:.2}" fill="{fill}"/>"#,
                b - a
            );
            let _ = writeln!(
                s,
                r##"<text x="{:.2}" y="{:.2}" fill="#555">{}</text>"##,
                MARGIN_L + pw + 6.0,
                (a + b) / 2.0 + 4.0,
                escape(&band.label)
            );
        }
        // Axes and ticks.
        let _ = writeln!(
            s,
            "<rect x=\"{MARGIN_L}\" y=\"{MARGIN_T}\" width=\"{pw}\" height=\"{ph}\" fill=\"none\" stroke=\"#333\"/>"
        );
        for t in ticks(x0, x1, 8) {
            let x = sx(t);
            let _ = writeln!(
                s,
                "<line x1=\"{x:.2}\" y1=\"{:.2}\" x2=\"{x:.2}\" y2=\"{:.2}\" stroke=\"#333\"/><text x=\"{x:.2}\" y=\"{:.2}\" text-anchor=\"middle\">{}</text>",
                MARGIN_T + ph,
                MARGIN_T + ph + 5.0,
                MARGIN_T + ph + 18.0,
                fmt_tick(t)
            );
        }
        let y_ticks: Vec<(f64, String)> = if self.y_tick_labels.is_empty() {
            ticks(y0, y1, 6)
                .into_iter()
                .map(|t| (t, fmt_tick(t)))
                .collect()
        } else {
            self.y_tick_labels.clone()
        };
        for (t, label) in y_ticks {
            if t < y0 || t > y1 {
                continue;
            }
            let y = sy(t);
            let _ = writeln!(
                s,
                "<line x1=\"{:.2}\" y1=\"{y:.2}\" x2=\"{MARGIN_L}\" y2=\"{y:.2}\" stroke=\"#333\"/><line x1=\"{MARGIN_L}\" y1=\"{y:.2}\" x2=\"{:.2}\" y2=\"{y:.2}\" stroke=\"#ddd\"/><text x=\"{:.2}\" y=\"{:.2}\" text-anchor=\"end\">{}</text>",
                MARGIN_L - 5.0,
                MARGIN_L + pw,
                MARGIN_L - 8.0,
                y + 4.0,
                escape(&label)
            );
        }
        let _ = writeln!(
            s,
            r#"<text x="{:.2}" y="{:.2}" text-anchor="middle">{}</text>"#,
            MARGIN_L + pw / 2.0,
            h - 8.0,
            escape(&self.x_label)
        );
        let _ = writeln!(
            s,
            r#"<text transform="translate(16 {:.2}) rotate(-90)" text-anchor="middle">{}</text>"#,
            MARGIN_T + ph / 2.0,
            escape(&self.y_label)
        );
        // Series, decimated to at most ~2 points per pixel column.
        s.push_str(r#"<g clip-path="url(#plot)">"#);
        for series in &self.series {
            let pts = decimate(&series.points, (pw * 2.0) as usize);
            match series.style {
                Style::Points => {
                    for &(x, y) in &pts {
                        if x.is_finite() && y.is_finite() {
                            let _ = write!(
                                s,
                                r#"<circle cx="{:.2}" cy="{:.2}" r="4" fill="{}"/>"#,
                                sx(x),
                                sy(y),
                                series.color
                            );
                        }
                    }
                }
                Style::Line | Style::Step => {
                    let mut d = String::new();
                    let mut pen_down = false;
                    let mut last_y = 0.0;
                    for &(x, y) in &pts {
                        if !(x.is_finite() && y.is_finite()) {
                            pen_down = false;
                            continue;
                        }
                        let (px, py) = (sx(x), sy(y));
                        if !pen_down {
                            let _ = write!(d, "M{px:.2} {py:.2}");
                            pen_down = true;
                        } else if series.style == Style::Step {
                            let _ = write!(d, "L{px:.2} {last_y:.2}L{px:.2} {py:.2}");
                        } else {
                            let _ = write!(d, "L{px:.2} {py:.2}");
                        }
                        last_y = py;
                    }
                    let _ = write!(
                        s,
                        r#"<path d="{d}" fill="none" stroke="{}" stroke-width="{}"/>"#,
                        series.color, series.width
                    );
                }
            }
        }
        s.push_str("</g>\n");
        // Legend.
        for (i, series) in self.series.iter().enumerate() {
            let y = MARGIN_T + 14.0 + i as f64 * 16.0;
            // Band labels sit right of the plot: keep the legend clear of them.
            let x = MARGIN_L + pw + if self.bands.is_empty() { 6.0 } else { 28.0 };
            let _ = writeln!(
                s,
                r#"<rect x="{x:.2}" y="{:.2}" width="14" height="4" fill="{}"/><text x="{:.2}" y="{:.2}">{}</text>"#,
                y - 4.0,
                series.color,
                x + 18.0,
                y + 1.0,
                escape(&series.label)
            );
        }
        s.push_str("</svg>\n");
        s
    }
}

/// A table of counts drawn as a heat map (confusion matrix).
pub fn heatmap(
    title: &str,
    row_labels: &[String],
    col_labels: &[String],
    cells: &[Vec<u64>],
) -> String {
    let cell = 46.0;
    let (left, top) = (90.0, 70.0);
    let w = left + cell * col_labels.len() as f64 + 20.0;
    let h = top + cell * row_labels.len() as f64 + 30.0;
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="DejaVu Sans, Arial, sans-serif" font-size="12"><rect width="{w}" height="{h}" fill="white"/>"#
    );
    let _ = writeln!(
        s,
        r#"<text x="{}" y="20" font-size="15" text-anchor="middle">{}</text>"#,
        w / 2.0,
        escape(title)
    );
    let _ = writeln!(
        s,
        r#"<text x="{}" y="42" text-anchor="middle">estimated class</text>"#,
        left + cell * col_labels.len() as f64 / 2.0
    );
    let _ = writeln!(
        s,
        r#"<text transform="translate(20 {}) rotate(-90)" text-anchor="middle">true class</text>"#,
        top + cell * row_labels.len() as f64 / 2.0
    );
    for (j, label) in col_labels.iter().enumerate() {
        let _ = writeln!(
            s,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
            left + cell * (j as f64 + 0.5),
            top - 8.0,
            escape(label)
        );
    }
    for (i, row) in cells.iter().enumerate() {
        let total: u64 = row.iter().sum();
        let y = top + cell * i as f64;
        let _ = writeln!(
            s,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"#,
            left - 8.0,
            y + cell / 2.0 + 4.0,
            escape(row_labels.get(i).map_or("", String::as_str))
        );
        for (j, &count) in row.iter().enumerate() {
            let frac = if total > 0 {
                count as f64 / total as f64
            } else {
                0.0
            };
            let shade = (255.0 - frac * 200.0).round() as u8;
            let x = left + cell * j as f64;
            let text_color = if frac > 0.6 { "white" } else { "black" };
            let _ = writeln!(
                s,
                "<rect x=\"{x:.1}\" y=\"{y:.1}\" width=\"{cell}\" height=\"{cell}\" fill=\"rgb({shade},{shade},255)\" stroke=\"#999\"/><text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\" fill=\"{text_color}\" font-size=\"10\">{}</text>",
                x + cell / 2.0,
                y + cell / 2.0 + 4.0,
                if total > 0 {
                    format!("{:.0}%", frac * 100.0)
                } else {
                    String::new()
                }
            );
        }
    }
    s.push_str("</svg>\n");
    s
}

/// Keeps the first and last point and, per bucket, the min and max in y (shape-preserving).
fn decimate(points: &[(f64, f64)], buckets: usize) -> Vec<(f64, f64)> {
    if points.len() <= 2 * buckets.max(1) {
        return points.to_vec();
    }
    let per = points.len().div_ceil(buckets);
    let mut out = Vec::with_capacity(2 * buckets + 2);
    for chunk in points.chunks(per) {
        let finite = chunk.iter().filter(|p| p.1.is_finite());
        let lo = finite.clone().min_by(|a, b| a.1.total_cmp(&b.1));
        let hi = finite.max_by(|a, b| a.1.total_cmp(&b.1));
        match (lo, hi) {
            (Some(&a), Some(&b)) => {
                if a.0 <= b.0 {
                    out.push(a);
                    out.push(b);
                } else {
                    out.push(b);
                    out.push(a);
                }
            }
            _ => out.push((chunk[0].0, f64::NAN)),
        }
    }
    out
}

/// Round tick values covering [lo, hi].
fn ticks(lo: f64, hi: f64, target: usize) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite()) || hi <= lo {
        return Vec::new();
    }
    let raw = (hi - lo) / target as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let mut t = (lo / step).ceil() * step;
    let mut out = Vec::new();
    while t <= hi + step * 1e-9 && out.len() < 50 {
        out.push(if t.abs() < step * 1e-9 { 0.0 } else { t });
        t += step;
    }
    out
}

fn fmt_tick(v: f64) -> String {
    let a = v.abs();
    if a != 0.0 && !(1e-3..1e5).contains(&a) {
        format!("{v:.1e}")
    } else {
        let s = format!("{v:.4}");
        let s = s.trim_end_matches('0').trim_end_matches('.');
        if s == "-0" { "0".into() } else { s.to_string() }
    }
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_cover_range() {
        assert_eq!(ticks(0.0, 10.0, 5), vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0]);
        assert!(ticks(1.0, 1.0, 5).is_empty());
    }

    #[test]
    fn chart_is_deterministic_and_survives_nan() {
        let mut c = Chart::new("t", "x", "y");
        c.series.push(Series::new(
            "a",
            (0..10_000)
                .map(|i| (i as f64, if i == 50 { f64::NAN } else { (i as f64).sin() }))
                .collect(),
            0,
            Style::Line,
        ));
        let a = c.to_svg();
        assert_eq!(a, c.to_svg());
        assert!(a.starts_with("<svg") && a.ends_with("</svg>\n"));
        assert!(!a.contains("NaN"));
        let h = heatmap("m", &["A".into()], &["A".into(), "-".into()], &[vec![3, 1]]);
        assert!(h.contains("75%"));
    }
}
