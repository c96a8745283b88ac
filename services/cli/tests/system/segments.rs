//! `roadprof segments`: per corner and 100 m of road its class, Gd(n0), waviness, IRI of the
//! estimated road, events and position; the IRI checked against `roadprof iri` of the true
//! road under the same odometer, positions against the fixes, bad positions named file:line.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::Command;

use crate::common;
use common::*;

fn run(args: &[&str]) -> std::process::Output {
    Command::new(roadprof()).args(args).output().unwrap()
}

/// Rows of a CSV as maps column → text.
fn table(path: &Path) -> Vec<std::collections::HashMap<String, String>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let names: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
    lines
        .map(|l| {
            names
                .iter()
                .cloned()
                .zip(l.split(',').map(String::from))
                .collect()
        })
        .collect()
}

fn num(row: &std::collections::HashMap<String, String>, key: &str) -> f64 {
    row[key].parse().unwrap_or(f64::NAN)
}

/// Adds `lat_deg,lon_deg` to a drive: a fix every `every` rows along a straight road going
/// north-east from (45, 7) (1e-5 degrees per metre of odometer), empty between fixes.
fn with_positions(src: &Path, dst: &Path, every: usize) {
    let text = std::fs::read_to_string(src).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap();
    let names: Vec<&str> = header.split(',').collect();
    let (it, iv) = (
        names.iter().position(|n| *n == "t_s").unwrap(),
        names.iter().position(|n| *n == "v_mps").unwrap(),
    );
    let mut out = format!("{header},lat_deg,lon_deg\n");
    let (mut x, mut last) = (0.0, None::<(f64, f64)>);
    for (i, line) in lines.enumerate() {
        let f: Vec<f64> = line
            .split(',')
            .map(|v| v.parse().unwrap_or(f64::NAN))
            .collect();
        if let Some((t0, v0)) = last {
            x += 0.5 * (v0 + f[iv]) * (f[it] - t0);
        }
        last = Some((f[it], f[iv]));
        if i % every == 0 {
            out.push_str(&format!("{line},{},{}\n", 45.0 + 1e-5 * x, 7.0 + 1e-5 * x));
        } else {
            out.push_str(&format!("{line},,\n"));
        }
    }
    std::fs::write(dst, out).unwrap();
}

/// The true road of a drive as a profile CSV on a 0.1 m grid of its odometer.
fn true_profile(drive: &Path, profile: &Path) {
    let rows = table(drive);
    let mut x = vec![0.0];
    for w in rows.windows(2) {
        let dt = num(&w[1], "t_s") - num(&w[0], "t_s");
        x.push(x.last().unwrap() + 0.5 * (num(&w[0], "v_mps") + num(&w[1], "v_mps")) * dt);
    }
    let z: Vec<f64> = rows.iter().map(|r| num(r, "z_r_true")).collect();
    let mut out = String::from("x_m,z_m\n");
    let mut j = 0;
    let mut k = 0;
    while k as f64 * 0.1 <= *x.last().unwrap() {
        let xi = k as f64 * 0.1;
        while j + 2 < x.len() && x[j + 1] <= xi {
            j += 1;
        }
        let f = if x[j + 1] > x[j] {
            ((xi - x[j]) / (x[j + 1] - x[j])).clamp(0.0, 1.0)
        } else {
            0.0
        };
        out.push_str(&format!("{xi},{}\n", z[j] + f * (z[j + 1] - z[j])));
        k += 1;
    }
    std::fs::write(profile, out).unwrap();
}

#[test]
fn segments_carry_class_iri_events_and_position() {
    let dir = scratch(&unique("segments"));
    let full = simulate(&dir, "full", "random-iso", 21);
    let drive = dir.join("drive.csv");
    with_positions(&full, &drive, 200);
    let out = dir.join("segments.csv");
    let (ok, stderr) = with_sedan("segments", &drive, &out);
    assert!(ok, "{stderr}");
    let header = std::fs::read_to_string(&out).unwrap();
    assert!(header.starts_with(
        "corner,start_m,end_m,t_start_s,t_end_s,class,gd_n0_m3,waviness,iri_m_per_km,events,lat_deg,lon_deg\n"
    ));
    let segs = table(&out);
    assert!(segs.len() >= 5, "{}", segs.len());

    // The IRI of the estimated road against the true road's, per 100 m (after the first).
    let profile = dir.join("profile.csv");
    true_profile(&full, &profile);
    let truth_out = dir.join("iri.csv");
    let r = run(&[
        "iri",
        profile.to_str().unwrap(),
        "--segment",
        "100",
        "--out",
        truth_out.to_str().unwrap(),
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let truth = table(&truth_out);
    let mut compared = 0;
    for (k, s) in segs.iter().enumerate() {
        assert_eq!(s["corner"], "-");
        assert!((num(s, "start_m") - 100.0 * k as f64).abs() < 1e-9);
        assert!(!s["class"].is_empty() || k == 0, "{s:?}");
        let (lat, lon) = (num(s, "lat_deg"), num(s, "lon_deg"));
        let mid = 0.5 * (num(s, "start_m") + num(s, "end_m"));
        // The fixes lie on a straight line: interpolated along the odometer, the midpoint's
        // position is the line's at that distance (within a fix spacing, 200 rows ≈ 8 m).
        assert!((lat - (45.0 + 1e-5 * mid)).abs() < 1e-4, "{s:?}");
        assert!((lon - (7.0 + 1e-5 * mid)).abs() < 1e-4, "{s:?}");
        if k > 0 && k < truth.len() {
            let (est, tru) = (num(s, "iri_m_per_km"), num(&truth[k], "iri_m_per_km"));
            assert!(
                (est / tru - 1.0).abs() < 0.1,
                "segment {k}: IRI {est} vs true {tru}"
            );
            compared += 1;
        }
    }
    assert!(compared >= 4);
}

#[test]
fn bad_positions_are_named_with_file_line_and_column() {
    let dir = scratch(&unique("segments-bad"));
    let full = simulate(&dir, "full", "random-iso", 2);
    let part = dir.join("part.csv");
    edit_csv(&full, &part, 100, &|_, _| None);
    let drive = dir.join("pos.csv");
    with_positions(&part, &drive, 10);
    let text = std::fs::read_to_string(&drive).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let cases = [
        (
            21,
            "95,7",
            "bad-lat.csv:22: column 'lat_deg': 95: expected a latitude in -90..90",
        ),
        (
            31,
            ",7.1",
            "bad-pair.csv:32: column 'lat_deg': empty: expected a value where lon_deg has one",
        ),
        (
            41,
            "45,181",
            "bad-lon.csv:42: column 'lon_deg': 181: expected a longitude in -180..180",
        ),
    ];
    for (row, fix, expected) in cases {
        let mut edited = lines.clone();
        let base = edited[row].rsplitn(3, ',').nth(2).unwrap().to_string();
        edited[row] = format!("{base},{fix}");
        let name = expected.split(':').next().unwrap();
        let path = dir.join(name);
        std::fs::write(&path, edited.join("\n") + "\n").unwrap();
        let (ok, stderr) = with_sedan("segments", &path, Path::new("-"));
        assert!(!ok);
        assert!(stderr.contains(expected), "{stderr}");
    }
    lines[0] = lines[0].replace(",lon_deg", ",lon");
    let path = dir.join("half.csv");
    std::fs::write(&path, lines.join("\n") + "\n").unwrap();
    let (ok, stderr) = with_sedan("replay", &path, Path::new("-"));
    assert!(!ok);
    assert!(
        stderr.contains("half.csv:1: missing column 'lon_deg'"),
        "{stderr}"
    );
}

#[test]
fn a_simulated_drive_on_a_route_has_positions_and_its_segments_lie_along_it() {
    let dir = scratch(&unique("route"));
    let drive = dir.join("drive.csv");
    let r = run(&[
        "simulate",
        "--scenario",
        "random-iso",
        "--seed",
        "3",
        "--gnss-hz",
        "5",
        "--out",
        drive.to_str().unwrap(),
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let rows = table(&drive);
    assert!(std::fs::read_to_string(&drive).unwrap().starts_with(
        "t_s,v_mps,z_s,z_us,z_def,zdd_s,zdd_us,f_damper,z_r_true,class_true,lat_deg,lon_deg\n"
    ));
    // 5 Hz fixes on a 200 Hz drive: every 40th row, empty between.
    let fixes: Vec<usize> = (0..rows.len())
        .filter(|i| !rows[*i]["lat_deg"].is_empty())
        .collect();
    assert!(fixes.len() > 100);
    assert!(
        fixes.windows(2).all(|w| w[1] - w[0] == 40),
        "{:?}",
        &fixes[..5]
    );
    let out = dir.join("segments.csv");
    let (ok, stderr) = with_sedan("segments", &drive, &out);
    assert!(ok, "{stderr}");
    let segs = table(&out);
    assert!(segs.len() >= 5);
    // Consecutive segments: their midpoints as far apart on the ground as along the odometer
    // (a route corner between them cuts a little).
    let mid =
        |s: &std::collections::HashMap<String, String>| 0.5 * (num(s, "start_m") + num(s, "end_m"));
    for w in segs.windows(2) {
        let at =
            |s: &std::collections::HashMap<String, String>| (num(s, "lat_deg"), num(s, "lon_deg"));
        let ground = roadprof_estimator::sim::great_circle_m(at(&w[0]), at(&w[1]));
        let along = mid(&w[1]) - mid(&w[0]);
        assert!(
            ground <= along + 0.5 && ground > 0.85 * along,
            "{ground} m on the ground for {along} m along, between {:?} and {:?}",
            w[0],
            w[1]
        );
    }
    // A bad route is named.
    for (route, says) in [
        ("45.0,5.0", "at least 2"),
        ("45.0,5.0;95.0,5.0", "lat_deg"),
        ("45.0,5.0;north,5.0", "latitude 'north' is not a number"),
    ] {
        let r = run(&[
            "simulate",
            "--scenario",
            "sine",
            "--gnss-hz",
            "1",
            "--route",
            route,
            "--out",
            dir.join("bad.csv").to_str().unwrap(),
        ]);
        let e = String::from_utf8_lossy(&r.stderr);
        assert!(!r.status.success() && e.contains(says), "{route}: {e}");
    }
}
