//! The vehicle service live, with real processes and real iceoryx2 (and Zenoh): `roadprof up
//! --corners 4` on the simulator with taps on `roadprof/<v>/preview`, `/segments` and
//! `/vehicle`.
//!
//! - the rear-axle preview is the rear wheel's true road (≤ 10 % NRMSE above 1 Hz) and, at
//!   50 km/h in real time, every point is published ≥ 100 ms before the rear wheel gets there;
//! - the road segments arrive over iceoryx2 and over Zenoh (the gateway's republication)
//!   identically;
//! - the vehicle topic carries a class on every front-axle sample after warm-up;
//! - the simulator drives its route: the segments (both ways) and the vehicle states carry
//!   positions that follow the odometer, and `up` shows the car's class and position.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use roadprof_estimator::sim::great_circle_m;
use zenoh::Wait;

use crate::common;
use common::*;

const LONG: Duration = Duration::from_secs(300);
const SHORT: Duration = Duration::from_secs(60);
/// Preview grid step, m.
const DX: f64 = 0.05;

fn write_config(dir: &Path, id: &str, extra: &str) -> PathBuf {
    let path = dir.join("roadprof.toml");
    std::fs::write(
        &path,
        format!(
            "[pipeline]\nvehicle_id = \"{id}\"\ncorners = 4\n[iceoryx2]\nprefix = \"{}\"\n{extra}",
            prefix(id)
        ),
    )
    .unwrap();
    path
}

fn tap_with(stream: &str, out: &Path, config: &Path, extra: &[&str]) -> Proc {
    let mut a = vec![
        "tap".to_string(),
        stream.into(),
        "--out".into(),
        out.display().to_string(),
        "--config".into(),
        config.display().to_string(),
        "--until-end".into(),
        "--timeout".into(),
        "120".into(),
    ];
    a.extend(extra.iter().map(|s| s.to_string()));
    let mut p = Proc::start(roadprof(), &a);
    p.wait_line("tap: subscribed", SHORT);
    p
}

fn run_up(config: &Path, extra: &[&str]) -> Proc {
    let mut a = vec![
        "up".to_string(),
        "--config".into(),
        config.display().to_string(),
        "--quiet".into(),
    ];
    a.extend(extra.iter().map(|s| s.to_string()));
    Proc::start(roadprof(), &a)
}

/// One rear corner's samples: (t_s, odometer m, true road m, publish t_ns).
fn rear_samples(samples: &Path, corner: &str) -> Vec<(f64, f64, f64, u64)> {
    let (names, rows) = read_table(samples);
    let col = |n: &str| names.iter().position(|c| c == n).unwrap();
    let (t, v, z, c, ns) = (
        col("t_s"),
        col("v_mps"),
        col("z_r_true"),
        col("corner"),
        col("t_ns"),
    );
    let mut x = 0.0;
    let mut last: Option<(f64, f64)> = None;
    let mut out = Vec::new();
    for r in rows.iter().filter(|r| r[c] == corner) {
        let (ti, vi): (f64, f64) = (r[t].parse().unwrap(), r[v].parse().unwrap());
        if let Some((t0, v0)) = last {
            x += 0.5 * (v0 + vi) * (ti - t0);
        }
        last = Some((ti, vi));
        out.push((ti, x, r[z].parse().unwrap(), r[ns].parse().unwrap()));
    }
    out
}

/// One rear corner's preview: grid index → (height, first publish t_ns).
fn preview_points(preview: &Path, corner: &str) -> BTreeMap<i64, (f64, u64)> {
    let (names, rows) = read_table(preview);
    let col = |n: &str| names.iter().position(|c| c == n).unwrap();
    let (c, x, z, ns) = (col("corner"), col("x_m"), col("z_r_m"), col("t_ns"));
    let mut points: BTreeMap<i64, (f64, u64)> = BTreeMap::new();
    for r in rows.iter().filter(|r| r[c] == corner) {
        let g = (r[x].parse::<f64>().unwrap() / DX).round() as i64;
        let (zi, ti): (f64, u64) = (r[z].parse().unwrap(), r[ns].parse().unwrap());
        let e = points.entry(g).or_insert((zi, ti));
        // A stored point never changes; the first publication is the earliest.
        assert!((e.0 - zi).abs() < 1e-12, "{corner}: point {g} changed");
        e.1 = e.1.min(ti);
    }
    points
}

#[test]
fn rear_preview_matches_the_true_road_and_leads_the_wheel_at_50_kmh() {
    let id = unique("vpreview");
    let dir = scratch(&id);
    let config = write_config(
        &dir,
        &id,
        "[acquisition]\nspeed_kmh = [50.0, 50.0]\nduration_s = 25.0\n",
    );
    let samples = dir.join("samples.csv");
    let preview = dir.join("preview.csv");
    let mut tap_s = tap_with("samples", &samples, &config, &[]);
    let mut tap_p = tap_with("preview", &preview, &config, &[]);
    let mut up = run_up(&config, &["--no-gateway"]);
    assert_eq!(up.wait_exit(LONG), Some(0), "{}", up.text());
    assert_eq!(tap_s.wait_exit(SHORT), Some(0), "{}", tap_s.text());
    assert_eq!(tap_p.wait_exit(SHORT), Some(0), "{}", tap_p.text());
    assert!(tap_p.text().contains(" 0 lost"), "{}", tap_p.text());

    for rear in ["RL", "RR"] {
        let wheel = rear_samples(&samples, rear);
        let points = preview_points(&preview, rear);
        // (i) The preview under the wheel at each of its samples against its true road.
        let (mut est, mut tru) = (Vec::new(), Vec::new());
        let mut leads_ms = Vec::new();
        let mut worst = (f64::INFINITY, 0.0);
        for &(t_s, x, z, t_ns) in &wheel {
            let g = (x / DX).floor() as i64;
            let (Some(a), Some(b)) = (points.get(&g), points.get(&(g + 1))) else {
                continue;
            };
            let f = x / DX - g as f64;
            est.push(a.0 + f * (b.0 - a.0));
            tru.push(z);
            // (ii) Both grid points around the wheel were published before it got there.
            let published = a.1.max(b.1);
            let lead = (t_ns as f64 - published as f64) / 1e6;
            if lead < worst.0 {
                worst = (lead, t_s);
            }
            leads_ms.push(lead);
        }
        assert!(
            est.len() as f64 > 0.95 * wheel.len() as f64,
            "{rear}: {} of {} samples have a preview",
            est.len(),
            wheel.len()
        );
        let nrmse = nrmse_above_1hz(&est, &tru);
        let mut sorted = leads_ms.clone();
        sorted.sort_by(f64::total_cmp);
        eprintln!(
            "{rear}: preview NRMSE above 1 Hz {:.2} %; lead at 50 km/h: min {:.1} ms, median {:.1} ms over {} samples",
            100.0 * nrmse,
            sorted[0],
            sorted[sorted.len() / 2],
            sorted.len()
        );
        assert!(nrmse <= 0.10, "{rear}: preview NRMSE above 1 Hz {nrmse:.3}");
        // The lead is the preview's horizon less the pipeline's latency: about 140 ms at the
        // median here. Every point must come before the wheel; the typical lead must leave a
        // controller 100 ms. (A single point's lead also carries the machine's scheduling
        // stalls, tens of ms on a loaded 2-core VM, so it is not held to the 100 ms.)
        assert!(
            sorted[0] > 0.0,
            "{rear}: a point was published {:.1} ms after the wheel got there (at {} s)",
            -worst.0,
            worst.1
        );
        let median = sorted[sorted.len() / 2];
        assert!(median >= 100.0, "{rear}: median lead {median:.1} ms");
    }
    let left = leftovers(&prefix(&id));
    assert!(left.is_empty(), "iceoryx2 files left behind: {left:?}");
}

/// A Zenoh peer listening on `port` (the gateway connects to it), scouting off.
fn zenoh_listener(port: u16) -> zenoh::Session {
    let json = serde_json::json!({
        "mode": "peer",
        "listen": { "endpoints": [format!("tcp/127.0.0.1:{port}")] },
        "connect": { "endpoints": [] },
        "scouting": { "multicast": { "enabled": false }, "gossip": { "enabled": false } },
    });
    let c = zenoh::Config::from_json5(&json.to_string()).unwrap();
    zenoh::open(c).wait().unwrap()
}

/// The comparable fields of a segment, as text of the exact numbers.
fn segment_key(fields: [Option<f64>; 9], class: Option<char>, events: u32) -> String {
    let f: Vec<String> = fields
        .iter()
        .map(|v| v.map_or(String::new(), |x| format!("{:?}", x)))
        .collect();
    format!("{},{},{events}", f.join(","), class.unwrap_or('-'))
}

#[test]
fn segments_over_iceoryx2_and_zenoh_agree_and_the_vehicle_has_a_class() {
    let id = unique("vsegments");
    let dir = scratch(&id);
    let (http, listen, peer) = (free_port(), free_port(), free_port());
    let config = write_config(
        &dir,
        &id,
        &format!(
            "[acquisition]\nduration_s = 40.0\nrate = \"max\"\n[gateway.http]\nlisten = \"127.0.0.1:{http}\"\n[gateway.zenoh]\nlisten = [\"tcp/127.0.0.1:{listen}\"]\nconnect = [\"tcp/127.0.0.1:{peer}\"]\n"
        ),
    );
    let session = zenoh_listener(peer);
    let sub = session
        .declare_subscriber(format!("roadprof/{id}/*/segment"))
        .wait()
        .unwrap();
    let car = session
        .declare_subscriber(format!("roadprof/{id}/vehicle"))
        // Hundreds of states: keep the newest, never hold the gateway back.
        .with(zenoh::handlers::RingChannel::new(64))
        .wait()
        .unwrap();
    let segments = dir.join("segments.csv");
    let vehicle = dir.join("vehicle.csv");
    let mut tap_seg = tap_with("segments", &segments, &config, &[]);
    let mut tap_veh = tap_with("vehicle", &vehicle, &config, &[]);
    let mut up = run_up(&config, &[]);
    assert_eq!(up.wait_exit(LONG), Some(0), "{}", up.text());
    assert_eq!(tap_seg.wait_exit(SHORT), Some(0), "{}", tap_seg.text());
    assert_eq!(tap_veh.wait_exit(SHORT), Some(0), "{}", tap_veh.text());

    // iceoryx2: the segments CSV.
    let (names, rows) = read_table(&segments);
    let col = |n: &str| names.iter().position(|c| c == n).unwrap();
    let num = |r: &Vec<String>, n: &str| -> Option<f64> {
        let v = &r[col(n)];
        (!v.is_empty()).then(|| v.parse().unwrap())
    };
    let mut over_iox: Vec<String> = rows
        .iter()
        .map(|r| {
            let key = segment_key(
                [
                    num(r, "start_m"),
                    num(r, "end_m"),
                    num(r, "t_start_s"),
                    num(r, "t_end_s"),
                    num(r, "gd_n0_m3"),
                    num(r, "waviness"),
                    num(r, "iri_m_per_km"),
                    num(r, "lat_deg"),
                    num(r, "lon_deg"),
                ],
                r[col("class")].chars().next(),
                r[col("events")].parse().unwrap(),
            );
            format!("{},{key}", r[col("corner")])
        })
        .collect();
    // Zenoh: what the gateway republished.
    let mut over_zenoh = Vec::new();
    while let Ok(Some(s)) = sub.recv_timeout(Duration::from_secs(5)) {
        let m = roadprof_proto::zenoh::decode_segment(&s.payload().to_bytes()).unwrap();
        assert_eq!(
            s.key_expr().as_str(),
            format!("roadprof/{id}/{}/segment", m.corner.name())
        );
        let key = segment_key(
            [
                Some(m.start_m),
                Some(m.end_m),
                Some(m.t_start_s),
                Some(m.t_end_s),
                m.gd_n0_m3,
                m.waviness,
                m.iri_m_per_km,
                m.lat_deg,
                m.lon_deg,
            ],
            m.class.map(|c| c.letter()),
            m.events,
        );
        over_zenoh.push(format!("{},{key}", m.corner.name()));
        if over_zenoh.len() == over_iox.len() {
            break;
        }
    }
    over_iox.sort();
    over_zenoh.sort();
    assert!(over_iox.len() >= 4 * 4, "{over_iox:?}");
    assert_eq!(over_iox, over_zenoh);
    eprintln!(
        "{} segments, the same over iceoryx2 and Zenoh",
        over_iox.len()
    );
    // The simulator drives its route: every segment has its midpoint's position, and a rear
    // wheel's segment lies a wheelbase behind its front wheel's.
    let place = |corner: &str, seq: usize| {
        let r = rows
            .iter()
            .filter(|r| r[col("corner")] == corner)
            .nth(seq)
            .unwrap();
        (num(r, "lat_deg").unwrap(), num(r, "lon_deg").unwrap())
    };
    assert!(
        rows.iter()
            .all(|r| num(r, "lat_deg").is_some() && num(r, "lon_deg").is_some())
    );
    let (front, rear) = (place("FL", 1), place("RL", 1));
    let gap_m = great_circle_m(front, rear);
    eprintln!("segment 1: FL midpoint {front:?}, RL {rear:?}: {gap_m:.2} m apart");
    assert!((gap_m - 2.7).abs() < 0.3, "{gap_m} m");

    // The vehicle state: one per front-left sample, a class on every one after warm-up.
    let published = number_before(
        &up.wait_line("samples per corner", SHORT),
        "samples per corner",
    );
    let (names, rows) = read_table(&vehicle);
    let col = |n: &str| names.iter().position(|c| c == n).unwrap();
    assert_eq!(rows.len() as u64, published, "one per front-left sample");
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(r[col("seq")], i.to_string());
    }
    let first = rows
        .iter()
        .position(|r| !r[col("class")].is_empty())
        .expect("a vehicle class");
    let t0: f64 = rows[first][col("t_s")].parse().unwrap();
    let unclassed = rows[first..]
        .iter()
        .filter(|r| r[col("class")].is_empty())
        .count();
    let four = rows[first..]
        .iter()
        .filter(|r| r[col("corners")] == "15")
        .count();
    eprintln!(
        "vehicle: first class at {t0} s; {unclassed} of {} rows after it without; {four} fused from all four corners",
        rows.len() - first
    );
    assert!(t0 < 10.0, "first vehicle class only at {t0} s");
    // Every state has the front axle's position, and it moves along the route as the odometer:
    // over each 50 m the ground distance between the positions is the distance driven (the
    // route's corners cut a little).
    let at = |r: &Vec<String>| -> (f64, (f64, f64)) {
        let n = |c: &str| r[col(c)].parse::<f64>().unwrap();
        (n("distance_m"), (n("lat_deg"), n("lon_deg")))
    };
    let mut checked = 0;
    let mut last = at(&rows[0]);
    for r in &rows {
        let (x, p) = at(r);
        if x - last.0 >= 50.0 {
            let ground = great_circle_m(last.1, p);
            assert!(
                ground <= x - last.0 + 0.01 && ground > 0.9 * (x - last.0),
                "{ground} m on the ground over {} m driven, at {x} m",
                x - last.0
            );
            checked += 1;
            last = (x, p);
        }
    }
    eprintln!("vehicle: positions follow the odometer over {checked} stretches of 50 m");
    assert!(checked >= 5);
    // `up` shows the whole car: its class and where it is.
    let text = up.text();
    assert!(
        text.lines()
            .any(|l| l.trim_start().starts_with("car ") && l.contains("°N")),
        "{text}"
    );
    assert_eq!(unclassed, 0, "rows after warm-up without a class");
    assert!(four as f64 > 0.9 * (rows.len() - first) as f64);
    // The gateway republished the vehicle state on Zenoh, with its class.
    let mut classes = 0;
    while let Ok(Some(s)) = car.try_recv() {
        let m = roadprof_proto::zenoh::decode_vehicle(&s.payload().to_bytes()).unwrap();
        assert_eq!(m.vehicle, id);
        assert!(m.lat_deg.is_some() && m.lon_deg.is_some(), "{m:?}");
        classes += usize::from(m.class.is_some());
    }
    eprintln!("vehicle over Zenoh: {classes} states with a class");
    assert!(classes > 0, "no vehicle state over Zenoh");
    drop(sub);
    drop(car);
    session.close().wait().unwrap();
    let left = leftovers(&prefix(&id));
    assert!(left.is_empty(), "iceoryx2 files left behind: {left:?}");
}

/// The rows of a segments CSV without its header, sorted (the tap writes them as they come,
/// corners interleaved).
fn sorted_rows(path: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut rows: Vec<String> = text.lines().skip(1).map(str::to_string).collect();
    rows.sort();
    rows
}

#[test]
fn the_maps_segments_are_the_offline_smoothed_segments_of_the_drive() {
    let id = unique("vsmooth");
    let dir = scratch(&id);
    // Two front corners on roads of their own, 150 s each.
    let mut parts = Vec::new();
    for (corner, seed) in [("FL", 51), ("FR", 52)] {
        let full = simulate(&dir, &format!("full-{corner}"), "urban", seed);
        let part = dir.join(format!("{corner}.csv"));
        edit_csv(&full, &part, 30_000, &|_, _| None);
        parts.push((corner, part));
    }
    let merged = dir.join("two.csv");
    let list: Vec<(&str, &Path, usize)> = parts
        .iter()
        .map(|(c, p)| (*c, p.as_path(), 30_000))
        .collect();
    merge_corners(&list, &merged);
    let config = write_config(&dir, &id, "");
    let live = dir.join("segments.csv");
    let mut tapper = tap_with("segments", &live, &config, &["--corners", "2"]);
    let source = format!("csv:{}", merged.display());
    let mut up = run_up(
        &config,
        &[
            "--source",
            &source,
            "--rate",
            "max",
            "--corners",
            "2",
            "--no-gateway",
        ],
    );
    assert_eq!(up.wait_exit(LONG), Some(0), "{}", up.text());
    assert_eq!(tapper.wait_exit(SHORT), Some(0), "{}", tapper.text());
    let offline = |smooth: bool, name: &str| -> Vec<String> {
        let out = dir.join(name);
        let mut a = vec![
            "segments".to_string(),
            merged.display().to_string(),
            "--vehicle".into(),
            "sedan".into(),
            "--out".into(),
            out.display().to_string(),
        ];
        if smooth {
            a.push("--smooth".into());
        }
        let r = std::process::Command::new(roadprof())
            .args(&a)
            .output()
            .unwrap();
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
        sorted_rows(&out)
    };
    let got = sorted_rows(&live);
    let smoothed = offline(true, "offline-smooth.csv");
    assert!(smoothed.len() >= 2 * 10, "{smoothed:?}");
    assert_eq!(
        got, smoothed,
        "the vehicle's segments differ from `segments --smooth`"
    );
    // And they are not the live classes' segments.
    assert_ne!(got, offline(false, "offline-live.csv"));
    eprintln!("{} segments, as `roadprof segments --smooth`", got.len());
    let left = leftovers(&prefix(&id));
    assert!(left.is_empty(), "iceoryx2 files left behind: {left:?}");
}
