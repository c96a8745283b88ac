//! `roadprof evaluate --report DIR` (`write_report`): every figure is written, is a well-formed
//! SVG document, and draws the series it is about with real data.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a failed unwrap is a failed test

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

fn roadprof(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_roadprof"))
        .args(args)
        .output()
        .expect("roadprof runs");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "roadprof {args:?} failed:\n{stderr}");
    stderr
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("roadprof-report-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// What one figure holds: its legend and label texts, and the drawn paths' point counts.
struct Figure {
    texts: Vec<String>,
    path_points: Vec<usize>,
    circles: usize,
    rects: usize,
}

fn parse(path: &Path) -> Figure {
    let text = std::fs::read_to_string(path).unwrap();
    let doc = roxmltree::Document::parse(&text)
        .unwrap_or_else(|e| panic!("{}: not well-formed XML: {e}", path.display()));
    let root = doc.root_element();
    assert_eq!(root.tag_name().name(), "svg", "{}", path.display());
    assert_eq!(
        root.tag_name().namespace(),
        Some("http://www.w3.org/2000/svg"),
        "{}",
        path.display()
    );
    for attr in ["width", "height", "viewBox"] {
        assert!(
            root.attribute(attr).is_some(),
            "{}: no {attr}",
            path.display()
        );
    }
    let mut fig = Figure {
        texts: Vec::new(),
        path_points: Vec::new(),
        circles: 0,
        rects: 0,
    };
    for node in doc.descendants().filter(|n| n.is_element()) {
        match node.tag_name().name() {
            "text" => fig.texts.push(node.text().unwrap_or("").to_string()),
            "path" => {
                let d = node.attribute("d").unwrap_or("");
                // Every coordinate of a drawn path is a finite number.
                let numbers: Vec<f64> = d
                    .split(|c: char| c.is_ascii_alphabetic() || c == ',' || c.is_whitespace())
                    .filter(|t| !t.is_empty())
                    .map(|t| {
                        t.parse::<f64>()
                            .unwrap_or_else(|_| panic!("{}: path coordinate {t:?}", path.display()))
                    })
                    .collect();
                assert!(
                    numbers.iter().all(|x| x.is_finite()),
                    "{}: {d}",
                    path.display()
                );
                fig.path_points.push(numbers.len() / 2);
            }
            "circle" => fig.circles += 1,
            "rect" => fig.rects += 1,
            _ => {}
        }
    }
    fig
}

fn has_text(fig: &Figure, name: &str, text: &str) {
    assert!(
        fig.texts.iter().any(|t| t.contains(text)),
        "{name}: no text {text:?} in {:?}",
        fig.texts
    );
}

#[test]
fn report_writes_every_figure_as_svg_with_its_series() {
    let dir = tmp("paper");
    let drive = dir.join("drive.csv");
    let figures = dir.join("report");
    // A noise-free speed-step drive (ISO A, then D) through the paper's method, so θ is drawn too.
    roadprof(&[
        "simulate",
        "--scenario",
        "speed-step",
        "--vehicle",
        "sedan",
        "--noise",
        "none",
        "--seed",
        "3",
        "--out",
        s(&drive),
    ]);
    let stderr = roadprof(&[
        "evaluate",
        s(&drive),
        "--vehicle",
        "sedan",
        "--observer",
        "paper",
        "--classifier",
        "paper",
        "--report",
        s(&figures),
    ]);
    let mut files: BTreeMap<String, Figure> = BTreeMap::new();
    for e in std::fs::read_dir(&figures).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        assert!(name.ends_with(".svg"), "unexpected file {name}");
        files.insert(name, parse(&p));
    }
    assert!(
        stderr.contains(&format!("report: {} figures", files.len())),
        "{stderr}"
    );
    for name in [
        "road.svg",
        "theta.svg",
        "frequency.svg",
        "roughness.svg",
        "classes.svg",
        "confusion.svg",
        "roc.svg",
    ] {
        assert!(
            files.contains_key(name),
            "{name} missing: {:?}",
            files.keys()
        );
    }
    let zooms: Vec<&String> = files
        .keys()
        .filter(|n| n.starts_with("road_zoom_"))
        .collect();
    assert!(!zooms.is_empty(), "no per-class zoom: {:?}", files.keys());

    // Each figure's legend names its series, and each series is drawn with many points.
    let long = |name: &str, min_paths: usize| {
        let f = &files[name];
        let drawn = f.path_points.iter().filter(|&&n| n >= 50).count();
        assert!(
            drawn >= min_paths,
            "{name}: {drawn} long paths, {:?}",
            f.path_points
        );
    };
    has_text(&files["road.svg"], "road.svg", "true road");
    has_text(&files["road.svg"], "road.svg", "estimate");
    long("road.svg", 2);
    for z in &zooms {
        has_text(&files[z.as_str()], z, "estimate");
        long(z, 2);
    }
    has_text(&files["theta.svg"], "theta.svg", "θ0");
    has_text(&files["theta.svg"], "theta.svg", "θ11"); // nQ = 12 by default
    long("theta.svg", 12);
    has_text(&files["frequency.svg"], "frequency.svg", "f estimate");
    long("frequency.svg", 1);
    has_text(&files["roughness.svg"], "roughness.svg", "Gd(n0) estimate");
    has_text(&files["roughness.svg"], "roughness.svg", "true class");
    for class in ["A", "D", "H"] {
        has_text(&files["roughness.svg"], "roughness.svg", class);
    }
    has_text(&files["classes.svg"], "classes.svg", "estimated class");
    has_text(&files["confusion.svg"], "confusion.svg", "true class");
    has_text(&files["confusion.svg"], "confusion.svg", "estimated class");
    assert!(files["confusion.svg"].rects > 4, "confusion: no cells");
    has_text(&files["roc.svg"], "roc.svg", "random");
    assert!(files["roc.svg"].circles >= 1, "roc: no class points");
}
