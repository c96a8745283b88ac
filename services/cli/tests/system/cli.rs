//! Tests of the real `roadprof` binary: determinism, error messages, the paper's sine test, and
//! every scenario and the drives committed under `tests/data` end to end.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers may panic: that is a failed test

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn roadprof(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_roadprof"))
        .args(args)
        .output()
        .expect("roadprof runs")
}

fn ok(args: &[&str]) -> Output {
    let out = roadprof(args);
    assert!(
        out.status.success(),
        "roadprof {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn fails_with(args: &[&str], expected: &str) {
    let out = roadprof(args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "roadprof {args:?} should fail");
    assert!(
        stderr.contains(expected),
        "roadprof {args:?}: stderr {stderr:?} should contain {expected:?}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("roadprof-cli-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn simulate_and_replay_are_byte_identical_for_the_same_seed() {
    let dir = tmp("determinism");
    let (a, b, c) = (dir.join("a.csv"), dir.join("b.csv"), dir.join("c.csv"));
    for (path, seed) in [(&a, "7"), (&b, "7"), (&c, "8")] {
        ok(&[
            "simulate",
            "--scenario",
            "speed-step",
            "--vehicle",
            "sedan",
            "--seed",
            seed,
            "--out",
            s(path),
        ]);
    }
    let read = |p: &Path| std::fs::read(p).unwrap();
    assert_eq!(read(&a), read(&b), "same seed, same CSV");
    assert_eq!(
        read(&a.with_extension("json")),
        read(&b.with_extension("json"))
    );
    assert_ne!(read(&a), read(&c), "another seed, another drive");
    for method in [["kalman", "spatial"], ["paper", "paper"]] {
        let (e1, e2) = (dir.join("e1.csv"), dir.join("e2.csv"));
        for e in [&e1, &e2] {
            ok(&[
                "replay",
                s(&a),
                "--vehicle",
                "sedan",
                "--out",
                s(e),
                "--observer",
                method[0],
                "--classifier",
                method[1],
            ]);
        }
        let out = read(&e1);
        assert_eq!(out, read(&e2), "replay {method:?} twice");
        let text = String::from_utf8(out).unwrap();
        let rows = text.lines().count() - 1;
        let input_rows = String::from_utf8(read(&a)).unwrap().lines().count() - 1;
        assert_eq!(rows, input_rows, "one estimate row per input row");
        assert!(
            !text.contains("nan") && !text.contains("inf"),
            "no NaN in the output"
        );
    }
}

#[test]
fn bad_input_is_reported_with_file_line_and_column() {
    let dir = tmp("bad");
    let header = "t_s,v_mps,z_s,z_us,z_def,zdd_s,zdd_us,f_damper,z_r_true,class_true\n";
    let cases = [
        ("empty.csv", String::new(), "empty.csv: empty file"),
        (
            "missing.csv",
            "t_s,v_mps,z_s\n0,1,2\n".to_string(),
            "missing.csv:1: missing column 'z_us'",
        ),
        (
            "count.csv",
            format!("{header}0,1,2,3\n"),
            "count.csv:2: 4 fields, expected 10",
        ),
        (
            "text.csv",
            format!("{header}0,8,0,0,0,0,0,x1,0,A\n"),
            "text.csv:2: column 'f_damper': 'x1' is not a number",
        ),
        (
            "time.csv",
            format!("{header}0.1,8,0,0,0,0,0,0,0,A\n0.05,8,0,0,0,0,0,0,0,A\n"),
            "time.csv:3: column 't_s'",
        ),
    ];
    for (name, text, expected) in cases {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        fails_with(
            &[
                "replay",
                s(&path),
                "--vehicle",
                "sedan",
                "--out",
                s(&dir.join("o.csv")),
            ],
            expected,
        );
        fails_with(&["evaluate", s(&path), "--vehicle", "sedan"], expected);
    }
    fails_with(
        &[
            "replay",
            s(&dir.join("absent.csv")),
            "--vehicle",
            "sedan",
            "--out",
            "-",
        ],
        "absent.csv: cannot read",
    );
    fails_with(
        &[
            "simulate",
            "--scenario",
            "moon",
            "--out",
            s(&dir.join("x.csv")),
        ],
        "sine, bumps, damping-steps, random-iso, speed-step, chirp, urban, highway",
    );
    for (flag, value, expected) in [
        (
            "--waviness",
            "0.5",
            "--waviness: '0.5' is not a waviness in 1 .. 3.5",
        ),
        ("--waviness", "2.4,1.6", "runs backwards"),
        ("--waviness", "two", "'two' is not a waviness"),
        (
            "--gd",
            "middle",
            "--gd: 'middle' is not one of centre, in-class",
        ),
        (
            "--events-per-km",
            "2000",
            "--events-per-km: 2000 is not a rate",
        ),
    ] {
        fails_with(
            &[
                "simulate",
                "--scenario",
                "urban",
                flag,
                value,
                "--out",
                s(&dir.join("x.csv")),
            ],
            expected,
        );
    }
    fails_with(
        &[
            "replay",
            s(&dir.join("empty.csv")),
            "--vehicle",
            "tractor",
            "--out",
            "-",
        ],
        "sedan, suv, compact, inove",
    );
    fails_with(
        &[
            "evaluate",
            s(&dir.join("empty.csv")),
            "--vehicle",
            "sedan",
            "--observer",
            "magic",
        ],
        "kalman, paper",
    );
    fails_with(
        &[
            "evaluate",
            s(&dir.join("empty.csv")),
            "--vehicle",
            "sedan",
            "--set",
            "observer.paper.lambda=-3",
        ],
        "lambda",
    );
}

#[test]
fn missing_values_are_counted_and_never_propagate() {
    let dir = tmp("nan");
    let drive = dir.join("d.csv");
    ok(&[
        "simulate",
        "--scenario",
        "speed-step",
        "--seed",
        "3",
        "--out",
        s(&drive),
    ]);
    let text = std::fs::read_to_string(&drive).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let holes = (200..lines.len()).step_by(97).count();
    for k in (200..lines.len()).step_by(97) {
        let mut f: Vec<String> = lines[k].split(',').map(str::to_string).collect();
        f[2 + k % 6] = if k % 2 == 0 {
            "nan".into()
        } else {
            "inf".into()
        };
        lines[k] = f.join(",");
    }
    let holed = dir.join("holed.csv");
    std::fs::write(&holed, lines.join("\n") + "\n").unwrap();
    for method in [["kalman", "spatial"], ["paper", "paper"]] {
        let out = dir.join("e.csv");
        let r = ok(&[
            "replay",
            s(&holed),
            "--vehicle",
            "sedan",
            "--out",
            s(&out),
            "--observer",
            method[0],
            "--classifier",
            method[1],
        ]);
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert!(
            stderr.contains(&format!("missing observations: {holes},")),
            "{stderr}"
        );
        let est = std::fs::read_to_string(&out).unwrap();
        assert!(!est.contains("nan") && !est.contains("inf"), "{method:?}");
        assert_eq!(est.lines().count(), lines.len());
    }
}

#[test]
fn paper_sine_test_converges_fast_and_rebuilds_the_road() {
    // The paper's Test #1: 7 Hz, 10 cm sine, passive suspension, nQ = 2, clean sensors.
    let dir = tmp("sine");
    let (calib, vehicle, sine) = (
        dir.join("cal.csv"),
        dir.join("car.toml"),
        dir.join("sine.csv"),
    );
    ok(&[
        "simulate",
        "--scenario",
        "calibration",
        "--noise",
        "none",
        "--seed",
        "4",
        "--out",
        s(&calib),
    ]);
    // On noise-free data the 5/5 model is over-sized: identify must refuse its unstable fit and
    // name the order that works.
    // The paper's rig identifies against the known road: --with-truth.
    fails_with(
        &["identify", s(&calib), "--out", s(&vehicle), "--with-truth"],
        "rerun with --na 4 --nb 4",
    );
    assert!(!vehicle.exists(), "nothing written on refusal");
    // From the sensor columns alone the quarter car is the result: the same unstable ARX fit
    // (of its own road estimate) is left out and named, and the car is written.
    let self_calibrated = dir.join("self.toml");
    let out = ok(&["identify", s(&calib), "--out", s(&self_calibrated)]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("not written") && text.contains("rerun with --na 4 --nb 4"),
        "{text}"
    );
    let file = std::fs::read_to_string(&self_calibrated).unwrap();
    assert!(
        file.contains("m_us_kg") && !file.contains("[arx]"),
        "{file}"
    );
    ok(&[
        "identify",
        s(&calib),
        "--out",
        s(&vehicle),
        "--with-truth",
        "--na",
        "4",
        "--nb",
        "4",
    ]);
    ok(&[
        "simulate",
        "--scenario",
        "sine",
        "--noise",
        "none",
        "--seed",
        "4",
        "--out",
        s(&sine),
    ]);
    let r = ok(&[
        "evaluate",
        s(&sine),
        "--vehicle",
        s(&vehicle),
        "--json",
        "--observer",
        "paper",
        "--classifier",
        "paper",
        "--set",
        "observer.paper.n_q=2",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
    let convergence = v["metrics"]["theta_convergence_s"].as_f64().unwrap();
    let nrmse = v["metrics"]["road_nrmse"].as_f64().unwrap();
    // The figures of docs/results.md ("own sine", 0.185 s and 0.34 % when set), with a margin.
    assert!(convergence < 0.5, "θ converged after {convergence} s");
    assert!(nrmse < 0.01, "road NRMSE {nrmse}");
}

/// A drive committed under `tests/data`: a file written by an earlier build must keep reading.
fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name)
}

/// `replay` and `evaluate --json` (the paper's method, which exercises every figure) of `drive`
/// with `vehicle`: one estimate row per drive row, and metrics over every row (the road NRMSE
/// too when `long`: a drive of a few seconds is shorter than the start-up it leaves out).
fn replays_and_evaluates(drive: &Path, vehicle: &str, work: &Path, long: bool) {
    let rows = std::fs::read_to_string(drive).unwrap().lines().count() - 1;
    let out = work.join("est.csv");
    ok(&["replay", s(drive), "--vehicle", vehicle, "--out", s(&out)]);
    let est = std::fs::read_to_string(&out).unwrap();
    let mut lines = est.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let class = header.iter().position(|h| *h == "class").unwrap();
    let mut n = 0;
    for line in lines {
        let fields: Vec<&str> = line.split(',').collect();
        assert_eq!(fields.len(), header.len(), "{drive:?}: {line}");
        assert!(
            ["-", "A", "B", "C", "D", "E", "F", "G", "H"].contains(&fields[class]),
            "{drive:?}: {line}"
        );
        assert!(
            !line.contains("NaN") && !line.contains("inf"),
            "{drive:?}: {line}"
        );
        n += 1;
    }
    assert_eq!(n, rows, "{drive:?}: one estimate per drive row");
    let r = ok(&[
        "evaluate",
        s(drive),
        "--vehicle",
        vehicle,
        "--json",
        "--observer",
        "paper",
        "--classifier",
        "paper",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
    let m = &v["metrics"];
    assert_eq!(m["total_samples"], v["rows"], "{drive:?}");
    assert_eq!(v["rows"].as_u64(), Some(rows as u64), "{drive:?}");
    let scored = m["scored_samples"].as_u64().unwrap();
    assert_eq!(
        m["overall_accuracy"].is_number(),
        scored > 0,
        "{drive:?}: {v}"
    );
    assert_eq!(m["road_nrmse"].is_number(), long, "{drive:?}: {v}");
}

#[test]
fn smooth_decides_with_a_long_look_ahead_that_set_can_still_change() {
    let drive = data("urban_noisy.csv");
    let look_ahead = |extra: &[&str]| {
        let mut args = vec!["evaluate", s(&drive), "--vehicle", "sedan", "--json"];
        args.extend_from_slice(extra);
        let v: serde_json::Value = serde_json::from_slice(&ok(&args).stdout).unwrap();
        assert_eq!(v["metrics"]["total_samples"], v["rows"], "{extra:?}: {v}");
        v["look_ahead_s"].as_f64().unwrap()
    };
    let live = look_ahead(&[]);
    let smooth = look_ahead(&["--smooth"]);
    let changed = look_ahead(&["--smooth", "--set", "classifier.spatial.lookahead_s=5"]);
    // The Kalman smoother's lag is in all three.
    assert!(
        (smooth - live - (30.0 - 0.45)).abs() < 1e-9,
        "{live} {smooth}"
    );
    assert!(
        (changed - live - (5.0 - 0.45)).abs() < 1e-9,
        "{live} {changed}"
    );
    // A drive shorter than the look-ahead still gets one estimate per row, at its end.
    let work = tmp("smooth");
    let out = work.join("est.csv");
    ok(&[
        "replay",
        s(&drive),
        "--vehicle",
        "sedan",
        "--smooth",
        "--out",
        s(&out),
    ]);
    let rows = std::fs::read_to_string(&drive).unwrap().lines().count();
    assert_eq!(std::fs::read_to_string(&out).unwrap().lines().count(), rows);
}

#[test]
fn committed_drives_load_replay_and_evaluate() {
    let work = tmp("committed");
    for name in ["urban_noisy.csv", "rig_inove_sine.csv"] {
        let drive = data(name);
        assert!(drive.exists(), "{drive:?} is part of the repository");
        let vehicle = if name.contains("inove") {
            "inove"
        } else {
            "sedan"
        };
        replays_and_evaluates(&drive, vehicle, &work, false);
    }
}

#[test]
fn every_scenario_simulates_identifies_replays_and_evaluates() {
    let work = tmp("scenarios");
    let cal = work.join("cal.csv");
    let vehicle = work.join("sedan.toml");
    ok(&[
        "simulate",
        "--scenario",
        "calibration",
        "--seed",
        "8",
        "--out",
        s(&cal),
    ]);
    // The paper observer in this loop needs the ARX model fitted against the true road.
    ok(&["identify", s(&cal), "--out", s(&vehicle), "--with-truth"]);
    for &scenario in roadprof_estimator::sim::SCENARIO_NAMES {
        let drive = work.join(format!("{scenario}.csv"));
        ok(&[
            "simulate",
            "--scenario",
            scenario,
            "--seed",
            "9",
            "--out",
            s(&drive),
        ]);
        replays_and_evaluates(&drive, s(&vehicle), &work, true);
    }
}

/// Copies a drive CSV keeping only the sensor columns (what a production car records).
fn strip_truth(from: &Path, to: &Path, max_rows: Option<usize>) {
    let text = std::fs::read_to_string(from).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let keep: Vec<usize> = header
        .iter()
        .enumerate()
        .filter(|(_, h)| !matches!(h.trim(), "z_r_true" | "class_true"))
        .map(|(i, _)| i)
        .collect();
    assert_eq!(keep.len(), 8, "{header:?}");
    let pick = |line: &str| {
        let f: Vec<&str> = line.split(',').collect();
        keep.iter().map(|&i| f[i]).collect::<Vec<_>>().join(",")
    };
    let mut out = pick(&header.join(",")) + "\n";
    for line in lines.take(max_rows.unwrap_or(usize::MAX)) {
        out += &pick(line);
        out.push('\n');
    }
    std::fs::write(to, out).unwrap();
}

/// The drive CSV `from` written to `to` with column `column` read one row late (each row takes
/// the previous row's value), as a sensor on a slower bus would deliver it.
/// Copies the drive CSV `from` to `to` with the values of `column` passed through `change`
/// (all rows at once, in order; empty cells included).
fn rewrite_column(from: &Path, to: &Path, column: &str, change: impl FnOnce(&mut [String])) {
    let text = std::fs::read_to_string(from).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap();
    let at = header.split(',').position(|h| h == column).unwrap();
    let mut rows: Vec<Vec<String>> = lines
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect();
    let mut values: Vec<String> = rows.iter().map(|r| r[at].clone()).collect();
    change(&mut values);
    let mut out = format!("{header}\n");
    for (row, value) in rows.iter_mut().zip(values) {
        row[at] = value;
        out += &row.join(",");
        out.push('\n');
    }
    std::fs::write(to, out).unwrap();
}

/// `column` of every row taken from the row before (the first row keeps its own).
fn one_row_late(from: &Path, to: &Path, column: &str) {
    rewrite_column(from, to, column, |v| {
        let first = v[0].clone();
        v.rotate_right(1);
        v[0] = first;
    });
}

/// `column` of every row times `factor`.
fn scaled_column(from: &Path, to: &Path, column: &str, factor: f64) {
    rewrite_column(from, to, column, |v| {
        for x in v.iter_mut().filter(|x| !x.is_empty()) {
            *x = (x.parse::<f64>().unwrap() * factor).to_string();
        }
    });
}

#[test]
fn identify_without_truth_writes_a_car_that_evaluates_well() {
    let dir = tmp("selfcal");
    let (cal, blind, vehicle, drive) = (
        dir.join("cal.csv"),
        dir.join("blind.csv"),
        dir.join("car.toml"),
        dir.join("drive.csv"),
    );
    ok(&[
        "simulate",
        "--scenario",
        "highway",
        "--vehicle",
        "suv",
        "--noise",
        "realistic",
        "--seed",
        "31",
        "--out",
        s(&cal),
    ]);
    strip_truth(&cal, &blind, None);
    let out = ok(&["identify", s(&blind), "--out", s(&vehicle)]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("from the sensor columns alone"), "{text}");
    assert!(text.contains("k_t") && text.contains(" ± "), "{text}");
    assert!(
        !text.contains("truth-based"),
        "no truth, no comparison: {text}"
    );
    let toml = std::fs::read_to_string(&vehicle).unwrap();
    assert!(toml.contains("k_t_n_per_m"), "{toml}");
    // `--also` pools more drives: the same drive twice halves the variance of every fit.
    let k_t_std_err = |text: &str| -> f64 {
        let line = text.lines().find(|l| l.starts_with("k_t")).unwrap();
        let after = line.split(" ± ").nth(1).unwrap();
        after.split_whitespace().next().unwrap().parse().unwrap()
    };
    let pooled = ok(&[
        "identify",
        s(&blind),
        "--also",
        s(&blind),
        "--out",
        s(&dir.join("pooled.toml")),
    ]);
    let pooled = String::from_utf8_lossy(&pooled.stdout);
    assert!(pooled.contains("pooled with 1 more drive(s)"), "{pooled}");
    let ratio = k_t_std_err(&pooled) / k_t_std_err(&text);
    assert!(
        (0.5..0.9).contains(&ratio),
        "pooled/single k_t standard error {ratio}"
    );
    fails_with(
        &[
            "identify",
            s(&cal),
            "--also",
            s(&cal),
            "--out",
            s(&dir.join("x.toml")),
            "--with-truth",
        ],
        "--also pools drives into the self-calibration",
    );
    // With truth columns present they only report the error.
    let out = ok(&["identify", s(&cal), "--out", s(&dir.join("car2.toml"))]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("truth-based fit"), "{text}");
    ok(&[
        "simulate",
        "--scenario",
        "random-iso",
        "--vehicle",
        "suv",
        "--noise",
        "realistic",
        "--seed",
        "32",
        "--out",
        s(&drive),
    ]);
    let r = ok(&["evaluate", s(&drive), "--vehicle", s(&vehicle), "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
    let acc = v["metrics"]["overall_accuracy"].as_f64().unwrap();
    assert!(acc > 0.97, "self-calibrated suv: accuracy {acc}");
}

#[test]
fn identify_refuses_a_drive_that_cannot_identify_the_car() {
    let dir = tmp("selfcal-refuse");
    let (cal, short, vehicle) = (
        dir.join("cal.csv"),
        dir.join("short.csv"),
        dir.join("car.toml"),
    );
    ok(&[
        "simulate",
        "--scenario",
        "calibration",
        "--noise",
        "realistic",
        "--seed",
        "33",
        "--out",
        s(&cal),
    ]);
    strip_truth(&cal, &short, Some(4000));
    fails_with(
        &["identify", s(&short), "--out", s(&vehicle)],
        "drive too short",
    );
    assert!(!vehicle.exists(), "nothing written on refusal");
    fails_with(
        &["identify", s(&short), "--out", s(&vehicle), "--with-truth"],
        "--with-truth needs the true road",
    );
    // The self-calibration's knobs reach it: a bad one is named, a strict one refuses the car.
    fails_with(
        &["identify", s(&cal), "--out", s(&vehicle), "--iv-lags", "0"],
        "iv_lags",
    );
    fails_with(
        &[
            "identify",
            s(&cal),
            "--out",
            s(&vehicle),
            "--max-rel-std-err",
            "0.0001",
        ],
        "not enough excitation",
    );
    // A damper force delivered 5 ms late is refused by name where corrections are off (it
    // would fit a wrong car); see `identify_corrects_a_late_channel_and_a_linkage` otherwise.
    let late = dir.join("late-force.csv");
    one_row_late(&cal, &late, "f_damper");
    fails_with(
        &[
            "identify",
            s(&late),
            "--out",
            s(&vehicle),
            "--correct-channels",
            "false",
        ],
        "channels disagree: f_damper is 1 sample(s) (5.0 ms) late",
    );
    assert!(!vehicle.exists(), "nothing written on refusal");
    // A deflection in mm is refused, corrections or not.
    let millimetres = dir.join("mm.csv");
    scaled_column(&cal, &millimetres, "z_def", 1000.0);
    fails_with(
        &["identify", s(&millimetres), "--out", s(&vehicle)],
        "not mm or cm",
    );
    assert!(!vehicle.exists(), "nothing written on refusal");
}

#[test]
fn identify_corrects_a_late_channel_and_a_linkage() {
    let dir = tmp("selfcal-align");
    let path = |name: &str| dir.join(name);
    for (scenario, seed, out) in [
        ("calibration", 35, "cal.csv"),
        ("random-iso", 36, "drive.csv"),
    ] {
        ok(&[
            "simulate",
            "--scenario",
            scenario,
            "--noise",
            "realistic",
            "--seed",
            &seed.to_string(),
            "--out",
            s(&path(out)),
        ]);
        // The force one row late and the deflection read on a linkage of ratio 0.7.
        let late = path(&format!("late-{out}"));
        one_row_late(&path(out), &late, "f_damper");
        scaled_column(&late, &path(&format!("installed-{out}")), "z_def", 0.7);
    }
    let clean = ok(&[
        "identify",
        s(&path("cal.csv")),
        "--out",
        s(&path("clean.toml")),
    ]);
    assert!(
        !String::from_utf8_lossy(&clean.stdout).contains("channels corrected"),
        "clean channels need no correction"
    );
    let out = ok(&[
        "identify",
        s(&path("installed-cal.csv")),
        "--out",
        s(&path("installed.toml")),
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("f_damper 1 sample(s) (5.0 ms) late; z_def read at 0.70"),
        "{text}"
    );
    let toml = std::fs::read_to_string(path("installed.toml")).unwrap();
    assert!(
        toml.contains("[sensors]") && toml.contains("f_damper_lag_samples = 1"),
        "{toml}"
    );
    let accuracy = |drive: &str, vehicle: &str| {
        let r = ok(&[
            "evaluate",
            s(&path(drive)),
            "--vehicle",
            s(&path(vehicle)),
            "--json",
        ]);
        let v: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
        v["metrics"]["overall_accuracy"].as_f64().unwrap()
    };
    let reference = accuracy("drive.csv", "clean.toml");
    let through = accuracy("installed-drive.csv", "installed.toml");
    assert!(reference > 0.95, "clean channels: {reference}");
    assert!(
        (through - reference).abs() < 0.005,
        "corrected channels {through} against clean {reference}"
    );
}

#[test]
fn evaluate_reports_the_body_accelerometer_bias_read_off_a_stop() {
    let dir = tmp("stopbias");
    let (clean, biased) = (dir.join("clean.csv"), dir.join("biased.csv"));
    // The urban scenario stops once.
    ok(&[
        "simulate",
        "--scenario",
        "urban",
        "--noise",
        "realistic",
        "--seed",
        "3",
        "--out",
        s(&clean),
    ]);
    rewrite_column(&clean, &biased, "zdd_s", |v| {
        for x in v.iter_mut() {
            *x = (x.parse::<f64>().unwrap() + 0.1).to_string();
        }
    });
    let bias_of = |drive: &Path| {
        let r = ok(&["evaluate", s(drive), "--vehicle", "sedan", "--json"]);
        let v: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
        v["body_accel_bias_mps2"].as_f64().unwrap()
    };
    assert_eq!(bias_of(&clean), 0.0, "nothing taken off a clean sensor");
    let found = bias_of(&biased);
    assert!((found - 0.1).abs() < 0.005, "0.1 m/s² read as {found}");
    let r = ok(&["evaluate", s(&biased), "--vehicle", "sedan"]);
    let text = String::from_utf8_lossy(&r.stdout);
    assert!(
        text.contains("body accelerometer bias read off the stops and taken off: +0.09"),
        "{text}"
    );
    // A speed channel reading 0 over 8 s of driving at 8.6–10.4 m/s: no stop for the bias,
    // and replay says so.
    let frozen = dir.join("frozen.csv");
    rewrite_column(&biased, &frozen, "v_mps", |v| {
        for x in &mut v[6_500..8_100] {
            *x = "0".into();
        }
    });
    let r = ok(&[
        "replay",
        s(&frozen),
        "--vehicle",
        "sedan",
        "--out",
        s(&dir.join("e.csv")),
    ]);
    let log = String::from_utf8_lossy(&r.stderr);
    assert!(
        log.contains(
            "because the car moved there (a speed channel reading zero while driving?): 1"
        ),
        "{log}"
    );
    assert!(
        log.contains("body accelerometer bias read off the stops and taken off, m/s²: +0.09"),
        "{log}"
    );
}
