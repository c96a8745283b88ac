//! `roadprof iri`: the table it writes, and the messages for broken profile files.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers may panic: that is a failed test

use crate::common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use roadprof_estimator::iri::iri_profile;

fn roadprof(args: &[&str]) -> Output {
    Command::new(common::roadprof())
        .args(args)
        .output()
        .expect("roadprof runs")
}

fn dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| common::scratch(&common::unique("iri")))
}

/// A 2-component test road, `n` samples at `dx` from `x0`.
fn elevations(n: usize, dx: f64) -> Vec<f64> {
    (0..n)
        .map(|i| {
            let x = i as f64 * dx;
            0.004 * (x / 2.9).sin() + 0.0015 * (x / 0.53 + 1.0).sin() + 0.01 * (x / 40.0).cos()
        })
        .collect()
}

/// Writes a profile CSV from (x, z) text pairs.
fn write(name: &str, header: &str, rows: impl Iterator<Item = String>) -> PathBuf {
    let p = dir().join(name);
    let mut text = format!("{header}\n");
    for r in rows {
        text += &r;
        text.push('\n');
    }
    std::fs::write(&p, text).unwrap();
    p
}

fn good(name: &str, n: usize, dx: f64, x0: f64) -> (PathBuf, Vec<f64>) {
    let z = elevations(n, dx);
    let p = write(
        name,
        "x_m,z_m",
        z.iter()
            .enumerate()
            .map(|(i, v)| format!("{},{v}", x0 + i as f64 * dx)),
    );
    (p, z)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn fails_with(p: &Path, expected: &str) {
    let out = roadprof(&["iri", s(p)]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{} should fail", p.display());
    assert!(
        stderr.contains(expected),
        "stderr {stderr:?} should contain {expected:?}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(out.stdout.is_empty(), "no table for a broken file");
}

#[test]
fn iri_table_matches_the_library_and_names_the_partial_tail() {
    // 260 m at 0.05 m from x0 = 1000: 100, 100 and a 60 m last segment (≥ half: written).
    let (p, z) = good("good.csv", 5201, 0.05, 1000.0);
    let out = roadprof(&["iri", s(&p)]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let table = String::from_utf8(out.stdout).unwrap();
    let mut lines = table.lines();
    assert_eq!(lines.next(), Some("start_m,end_m,iri_m_per_km"));
    let rows: Vec<[f64; 3]> = lines
        .map(|l| {
            let v: Vec<f64> = l.split(',').map(|f| f.parse().unwrap()).collect();
            [v[0], v[1], v[2]]
        })
        .collect();
    let lib = iri_profile(&z, 0.05, 1000.0, 100.0).unwrap();
    assert_eq!(rows.len(), 3);
    for (r, l) in rows.iter().zip(&lib.segments) {
        assert!((r[0] - l.start_m).abs() < 1e-9 && (r[1] - l.end_m).abs() < 1e-9);
        assert_eq!(r[2], l.iri_m_per_km, "written in round-trip form");
        assert!(r[2] > 0.5, "a rough test road: {r:?}");
    }
    assert!(
        (rows[2][1] - 1260.0).abs() < 1e-6,
        "real end of the last segment"
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    let overall = format!("IRI {:.3} m/km", lib.summary.iri_m_per_km);
    assert!(
        stderr.contains(&overall),
        "{stderr:?} should hold {overall:?}"
    );

    // --out writes the same table; a 30 m tail is not a row, and stderr says so.
    let (p2, _) = good("tail.csv", 4601, 0.05, 0.0);
    let file = dir().join("tail-iri.csv");
    let out = roadprof(&["iri", s(&p2), "--segment", "100", "--out", s(&file)]);
    assert!(out.status.success());
    let written = std::fs::read_to_string(&file).unwrap();
    assert_eq!(
        written.lines().count(),
        3,
        "header and two segments: {written}"
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("the last 30"), "{stderr}");
    let stdout = roadprof(&["iri", s(&p2)]).stdout;
    assert_eq!(String::from_utf8(stdout).unwrap(), written);
}

/// 200 rows at 0.25 m with row `at` (line `at + 2`) replaced by `text`.
fn with_row(name: &str, at: usize, text: &str) -> PathBuf {
    let row = |i: usize| format!("{},{}", i as f64 * 0.25, 0.001 * (i % 7) as f64);
    write(
        name,
        "x_m,z_m",
        (0..200).map(|i| if i == at { text.to_string() } else { row(i) }),
    )
}

#[test]
fn broken_profiles_fail_naming_file_line_and_field() {
    // Line numbers: header = 1, row i on line i + 2. (file, row replaced, its text, message)
    let replaced: [(&str, usize, &str, &str); 6] = [
        (
            "uneven.csv",
            120,
            "30.075,0",
            "uneven.csv:122: column 'x_m': 30.075 is off the equally spaced grid",
        ),
        (
            "text.csv",
            5,
            "1.25,abc",
            "text.csv:7: column 'z_m': 'abc' is not a number",
        ),
        (
            "nan.csv",
            9,
            "2.25,nan",
            "nan.csv:11: column 'z_m': 'nan': expected a finite number",
        ),
        (
            "empty-field.csv",
            3,
            ",0",
            "empty-field.csv:5: column 'x_m': '': expected a finite number",
        ),
        (
            "back.csv",
            50,
            "12,0",
            "back.csv:52: column 'x_m': 12 does not increase (line 51: 12.25)",
        ),
        (
            "fields.csv",
            60,
            "15,0,1",
            "fields.csv:62: 3 fields, expected 2",
        ),
    ];
    let mut cases: Vec<(PathBuf, &str)> = replaced
        .iter()
        .map(|(name, at, text, msg)| (with_row(name, *at, text), *msg))
        .collect();
    cases.extend([
        (
            write(
                "missing.csv",
                "x_m,height",
                (0..200).map(|i| format!("{i},0")),
            ),
            "missing.csv:1: missing column 'z_m'",
        ),
        (
            write(
                "short.csv",
                "x_m,z_m",
                (0..44).map(|i| format!("{},0", i as f64 * 0.25)),
            ),
            "short.csv:45: the profile ends 10.75 m after its start",
        ),
        (
            write(
                "coarse.csv",
                "x_m,z_m",
                (0..40).map(|i| format!("{},0", i as f64 * 0.5)),
            ),
            "coarse.csv: sample interval 0.5 m",
        ),
        (
            write("header.csv", "x_m,z_m", std::iter::empty()),
            "header.csv: no data rows after the header",
        ),
    ]);
    for (path, expected) in &cases {
        fails_with(path, expected);
    }
    let out = roadprof(&["iri", s(&cases[0].0), "--segment", "0"]);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("--segment 0: expected a positive length")
    );
}
