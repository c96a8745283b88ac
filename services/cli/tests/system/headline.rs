//! The headline figures of `README.md` and `docs/results.md`, pinned as lower bounds on drives
//! this test simulates (so a regression of the default method shows here, not in a user's
//! drive): the car is identified from its own noisy calibration drive, as a user would, and the
//! default method is scored on noisy drives of the paper's kinds and on an urban drive.
//!
//! The bounds sit a few points under the figures measured when they were set (given beside
//! each), so that they catch a regression without pinning the last digit.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a failed unwrap is a failed test

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

fn roadprof(args: &[&str]) -> Vec<u8> {
    let out = Command::new(env!("CARGO_BIN_EXE_roadprof"))
        .args(args)
        .output()
        .expect("roadprof runs");
    assert!(
        out.status.success(),
        "roadprof {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out.stdout
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("roadprof-headline-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `roadprof simulate` of `scenario` for the sedan with realistic sensor noise, every ISO piece
/// at waviness `waviness`.
fn simulate(dir: &Path, scenario: &str, seed: u64, waviness: &str) -> PathBuf {
    let out = dir.join(format!("{scenario}-{seed}-w{waviness}.csv"));
    roadprof(&[
        "simulate",
        "--scenario",
        scenario,
        "--vehicle",
        "sedan",
        "--noise",
        "realistic",
        "--seed",
        &seed.to_string(),
        "--waviness",
        waviness,
        "--out",
        s(&out),
    ]);
    out
}

/// The metrics of `evaluate --json` with the default method.
fn metrics(drive: &Path, vehicle: &Path) -> Value {
    let out = roadprof(&["evaluate", s(drive), "--vehicle", s(vehicle), "--json"]);
    let v: Value = serde_json::from_slice(&out).unwrap();
    v["metrics"].clone()
}

#[test]
fn default_method_on_noisy_simulated_drives_meets_the_documented_accuracy() {
    let dir = tmp("default");
    let vehicle = dir.join("sedan.toml");
    let cal = simulate(&dir, "calibration", 1, "2");
    roadprof(&["identify", s(&cal), "--out", s(&vehicle)]);
    // (scenario, seed, waviness of every ISO piece, lower bounds of the overall accuracy and of
    // ±1 class). Measured when set: random-iso 98.9 / 99.6 %, speed-step 99.5 / 99.5 %, urban
    // 98.4 / 99.4 %; urban on roads all at w = 1.6 / 2.4 97.8 / 98.6 % overall (83.4 / 87.4 %
    // before the drive's waviness was learnt) (docs/results.md, "Pinned by a test").
    for (scenario, seed, waviness, overall, within_one) in [
        ("random-iso", 2, "2", 0.96, 0.98),
        ("speed-step", 3, "2", 0.96, 0.98),
        ("urban", 4, "2", 0.96, 0.98),
        ("urban", 4, "1.6", 0.94, 0.98),
        ("urban", 4, "2.4", 0.94, 0.98),
    ] {
        let drive = simulate(&dir, scenario, seed, waviness);
        let m = metrics(&drive, &vehicle);
        let got = m["overall_accuracy"].as_f64().unwrap();
        let one = m["within_one_class"].as_f64().unwrap();
        eprintln!("{scenario} seed {seed} w {waviness}: overall {got:.4}, ±1 class {one:.4}");
        assert!(
            got >= overall,
            "{scenario}: overall accuracy {got} < {overall}: {m}"
        );
        assert!(
            one >= within_one,
            "{scenario}: ±1 class {one} < {within_one}: {m}"
        );
        // Most of the drive is scored: the figures are about the whole drive.
        let (scored, total) = (
            m["scored_samples"].as_u64().unwrap(),
            m["total_samples"].as_u64().unwrap(),
        );
        assert!(
            2 * scored > total,
            "{scenario}: {scored} of {total} samples scored"
        );
    }
}
