//! Drives of several corners (a `corner` column): offline `replay`/`evaluate` and the
//! pipeline (`up --source csv:FILE`) give each corner its own channels and estimators, so each
//! corner's rows equal the replay of that corner's recording alone; bad corner rows are
//! reported with file:line.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use crate::common;
use common::*;

const LONG: Duration = Duration::from_secs(300);
const SHORT: Duration = Duration::from_secs(60);

/// Rows per corner of the merged drive; RR's recording stops early.
const CORNERS: [(&str, u64, usize); 4] = [
    ("FL", 31, 2400),
    ("FR", 32, 2400),
    ("RL", 33, 2400),
    ("RR", 34, 1500),
];

/// Four one-corner drives (different roads) cut to their rows, and their merge.
fn four_corner_drive(dir: &Path) -> (Vec<PathBuf>, PathBuf) {
    let mut parts = Vec::new();
    for (corner, seed, rows) in CORNERS {
        let full = simulate(dir, &format!("full-{corner}"), "random-iso", seed);
        let part = dir.join(format!("{corner}.csv"));
        edit_csv(&full, &part, rows, &|_, _| None);
        parts.push(part);
    }
    let merged = dir.join("four.csv");
    let list: Vec<(&str, &Path, usize)> = CORNERS
        .iter()
        .zip(&parts)
        .map(|((c, _, rows), p)| (*c, p.as_path(), *rows))
        .collect();
    merge_corners(&list, &merged);
    (parts, merged)
}

/// Each corner's rows of `file` (estimates with a corner column) are the replay of that corner's
/// recording alone, byte for byte.
fn each_corner_is_its_recording(dir: &Path, parts: &[PathBuf], file: &Path) {
    for ((corner, _, _), part) in CORNERS.iter().zip(parts) {
        let alone = dir.join(format!("{corner}-est.csv"));
        replay(part, &alone);
        assert!(
            std::fs::read_to_string(&alone).unwrap() == rows_of_corner(file, corner),
            "corner {corner} of {} differs from its recording replayed alone",
            file.display()
        );
    }
}

/// Runs `roadprof up --rate max --quiet --no-gateway` with `extra` until it exits, then waits
/// for `tapper` to finish; returns `up`'s log.
fn run_up_max(extra: &[&str], id: &str, tapper: &mut Proc) -> String {
    let mut a: Vec<String> = ["up", "--rate", "max", "--quiet", "--no-gateway"]
        .iter()
        .chain(extra)
        .map(|s| s.to_string())
        .collect();
    a.extend(ipc_args(id));
    let mut up = Proc::start(roadprof(), &a);
    assert_eq!(up.wait_exit(LONG), Some(0), "{}", up.text());
    assert_eq!(tapper.wait_exit(SHORT), Some(0), "{}", tapper.text());
    up.text()
}

fn run(args: &[&str]) -> std::process::Output {
    Command::new(roadprof()).args(args).output().unwrap()
}

#[test]
fn each_corner_of_a_drive_replays_as_its_own_recording() {
    let dir = scratch(&unique("corners-offline"));
    let (parts, merged) = four_corner_drive(&dir);
    let out = dir.join("four-est.csv");
    let (ok, stderr) = with_sedan("replay", &merged, &out);
    assert!(ok, "{stderr}");
    assert!(
        stderr.contains("corner RR: 1500 rows; ends at t_s"),
        "{stderr}"
    );
    assert!(stderr.contains("corner FL: 2400 rows\n"), "{stderr}");
    each_corner_is_its_recording(&dir, &parts, &out);

    // evaluate: one result per corner, in corner order; --corner picks one.
    let evaluate = |drive: &Path, extra: &[&str]| -> serde_json::Value {
        let mut args = vec![
            "evaluate",
            drive.to_str().unwrap(),
            "--vehicle",
            "sedan",
            "--json",
        ];
        args.extend_from_slice(extra);
        let r = run(&args);
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
        serde_json::from_slice(&r.stdout).unwrap()
    };
    let json = evaluate(&merged, &[]);
    let corners = json["corners"].as_object().unwrap();
    let names: Vec<&String> = corners.keys().collect();
    assert_eq!(names, ["FL", "FR", "RL", "RR"]);
    assert_eq!(corners["RR"]["rows"], 1500);
    let one = evaluate(&merged, &["--corner", "FR"]);
    let alone = evaluate(&parts[1], &[]);
    assert_eq!(one["metrics"], alone["metrics"]);
    assert_eq!(one["metrics"], corners["FR"]["metrics"]);

    // identify takes one corner of it.
    let r = run(&[
        "identify",
        merged.to_str().unwrap(),
        "--out",
        dir.join("car.toml").to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success());
    assert!(
        stderr.contains("a drive of FL, FR, RL, RR ('corner' column)")
            && stderr.contains("--corner"),
        "{stderr}"
    );
}

#[test]
fn bad_corner_rows_are_reported_with_file_and_line() {
    let dir = scratch(&unique("corners-bad"));
    let full = simulate(&dir, "full", "random-iso", 3);
    let part = dir.join("part.csv");
    edit_csv(&full, &part, 50, &|_, _| None);
    let merged = dir.join("two.csv");
    merge_corners(&[("FL", &part, 50), ("FR", &part, 50)], &merged);
    let text = std::fs::read_to_string(&merged).unwrap();
    let cases = [
        // Line 3 is FR's first row: an unknown name there; then FR's second row (line 5)
        // repeats its first.
        (
            "name.csv",
            text.replacen(",FR\n", ",XR\n", 2),
            "name.csv:3: column 'corner': 'XR' is not a corner",
        ),
        (
            "twice.csv",
            {
                let mut lines: Vec<String> = text.lines().map(String::from).collect();
                lines[4] = lines[2].clone();
                lines.join("\n") + "\n"
            },
            "twice.csv:5: corner FR at t_s = 0 again (first at line 3)",
        ),
    ];
    for (name, content, expected) in cases {
        let path = dir.join(name);
        std::fs::write(&path, content).unwrap();
        for args in [
            vec![
                "replay",
                path.to_str().unwrap(),
                "--vehicle",
                "sedan",
                "--out",
                "-",
            ],
            vec!["evaluate", path.to_str().unwrap(), "--vehicle", "sedan"],
        ] {
            let r = run(&args);
            let stderr = String::from_utf8_lossy(&r.stderr);
            assert!(!r.status.success(), "{args:?} should fail");
            assert!(stderr.contains(expected), "{args:?}: {stderr}");
            assert!(!stderr.contains("panicked"), "{stderr}");
        }
    }
}

#[test]
fn the_pipeline_gives_each_corner_of_a_drive_its_own_channels() {
    let id = unique("corners-up");
    let dir = scratch(&id);
    let (parts, merged) = four_corner_drive(&dir);
    let states = dir.join("states.csv");
    let mut tapper = tap("states", &states, &whole_drive("4"), &id);
    // No --corners: a drive of four corners runs on four.
    let source = format!("csv:{}", merged.display());
    let log = run_up_max(&["--source", &source], &id, &mut tapper);
    assert!(log.contains("(4 corners"), "{log}");
    assert!(
        log.contains("published samples FL 2400, FR 2400, RL 2400, RR 1500"),
        "{log}"
    );
    assert!(log.contains("corner RR ends at t_s"), "{log}");
    each_corner_is_its_recording(&dir, &parts, &states);
    let left = leftovers(&prefix(&id));
    assert!(left.is_empty(), "iceoryx2 files left behind: {left:?}");
}

#[test]
fn rear_rows_preview_the_road_their_front_wheel_estimated() {
    // A four-corner drive from the simulator through the services (the rear wheels drive the
    // front's road a wheelbase later), recorded by `tap samples`, then replayed.
    let id = unique("preview");
    let dir = scratch(&id);
    let samples = dir.join("samples.csv");
    let mut tapper = tap("samples", &samples, &whole_drive("4"), &id);
    run_up_max(&["--duration", "30"], &id, &mut tapper);
    let est = dir.join("estimates.csv");
    let (ok, stderr) = with_sedan("replay", &samples, &est);
    assert!(ok, "{stderr}");

    let truth: std::collections::HashMap<(String, String), f64> = {
        let text = std::fs::read_to_string(&samples).unwrap();
        let mut lines = text.lines();
        let names: Vec<&str> = lines.next().unwrap().split(',').collect();
        let col = |n: &str| names.iter().position(|c| *c == n).unwrap();
        let (t, z, c) = (col("t_s"), col("z_r_true"), col("corner"));
        lines
            .map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                ((f[c].to_string(), f[t].to_string()), f[z].parse().unwrap())
            })
            .collect()
    };
    let text = std::fs::read_to_string(&est).unwrap();
    let mut lines = text.lines();
    let names: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(names[names.len() - 2..], ["preview_z_r_m", "vehicle_class"]);
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    let last = names.len() - 2;
    for rear in ["RL", "RR"] {
        let mine: Vec<&Vec<&str>> = rows.iter().filter(|r| r[0] == rear).collect();
        let (mut preview, mut tru) = (Vec::new(), Vec::new());
        for r in &mine {
            if !r[last].is_empty() {
                preview.push(r[last].parse::<f64>().unwrap());
                tru.push(truth[&(rear.to_string(), r[1].to_string())]);
            }
        }
        // Only the first wheelbase of the drive has no preview.
        assert!(
            preview.len() as f64 > 0.98 * mine.len() as f64,
            "{rear}: {} of {}",
            preview.len(),
            mine.len()
        );
        let nrmse = nrmse_above_1hz(&preview, &tru);
        assert!(nrmse <= 0.10, "{rear}: preview NRMSE above 1 Hz {nrmse:.3}");
        // Front rows have no preview.
        assert!(
            rows.iter()
                .filter(|r| r[0] == "FL")
                .all(|r| r[last].is_empty())
        );
    }
    let left = leftovers(&prefix(&id));
    assert!(left.is_empty(), "iceoryx2 files left behind: {left:?}");
}
