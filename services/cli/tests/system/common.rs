//! Helpers of the system tests (every module of `main.rs`): the real binary, unique
//! ids, processes with timeouts, and the shared-memory check.
//!
//! These tests live in the package of the `roadprof` binary so that Cargo builds it for them
//! (`CARGO_BIN_EXE_roadprof`) in the same build as everything else: `roadprof up` runs every
//! service as `roadprof service <name>`, so no other binary is needed and no test builds
//! anything. Every test uses its own vehicle id and iceoryx2 prefix, so tests run in parallel
//! and can check that they left nothing behind.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::time::{Duration, Instant};

/// The `roadprof` binary Cargo built for this test run.
pub fn roadprof() -> &'static Path {
    Path::new(env!("CARGO_BIN_EXE_roadprof"))
}

/// Arguments that run service `name` (acquisition, observer, classifier, gateway) in a
/// `roadprof` process, followed by `args`.
pub fn service_args(name: &str, args: Vec<String>) -> Vec<String> {
    let mut v = vec!["service".to_string(), name.to_string()];
    v.extend(args);
    v
}

/// A unique id for this test: used as vehicle id and in the iceoryx2 prefix.
pub fn unique(tag: &str) -> String {
    static N: AtomicU32 = AtomicU32::new(0);
    format!(
        "{tag}{}x{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

/// The iceoryx2 prefix of test id `id`.
pub fn prefix(id: &str) -> String {
    format!("rpt{id}_")
}

/// The common arguments of a test pipeline.
pub fn ipc_args(id: &str) -> Vec<String> {
    vec![
        "--vehicle-id".into(),
        id.into(),
        "--iox-prefix".into(),
        prefix(id),
    ]
}

/// A scratch directory for one test.
pub fn scratch(id: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("roadprof-tests-{id}"));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A child process whose stderr lines are collected; killed when dropped.
pub struct Proc {
    /// The child.
    pub child: Child,
    lines: Receiver<String>,
    /// Every stderr line read so far.
    pub log: Vec<String>,
    name: String,
}

impl Proc {
    /// Starts `program args`.
    pub fn start(program: &Path, args: &[String]) -> Proc {
        let mut child = Command::new(program)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {}: {e}", program.display()));
        let err = child.stderr.take().unwrap();
        let (tx, rx) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Proc {
            child,
            lines: rx,
            log: Vec::new(),
            name: program
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
        }
    }

    /// Waits up to `timeout` for a stderr line containing `needle`; returns it.
    pub fn wait_line(&mut self, needle: &str, timeout: Duration) -> String {
        if let Some(l) = self.log.iter().find(|l| l.contains(needle)) {
            return l.clone();
        }
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    let hit = line.contains(needle);
                    self.log.push(line.clone());
                    if hit {
                        return line;
                    }
                }
                Err(RecvTimeoutError::Timeout) | Err(RecvTimeoutError::Disconnected) => {
                    panic!(
                        "{}: no line with {needle:?} within {timeout:?}; log:\n{}",
                        self.name,
                        self.log.join("\n")
                    )
                }
            }
        }
    }

    /// Waits up to `timeout` for the process to exit; returns its exit code (None = signal).
    pub fn wait_exit(&mut self, timeout: Duration) -> Option<i32> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                // Collect the rest of the log.
                while let Ok(line) = self.lines.recv_timeout(Duration::from_millis(200)) {
                    self.log.push(line);
                }
                return status.code();
            }
            if Instant::now() >= deadline {
                let _ = self.child.kill();
                panic!(
                    "{} did not exit within {timeout:?}; log:\n{}",
                    self.name,
                    self.log.join("\n")
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The whole log so far as one string.
    pub fn text(&self) -> String {
        self.log.join("\n")
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Sends `signal` (a `kill` signal name such as "KILL", "STOP", "CONT") to `pid`.
pub fn signal(pid: u32, signal: &str) {
    let status = Command::new("kill")
        .arg(format!("-{signal}"))
        .arg(pid.to_string())
        .status()
        .unwrap();
    assert!(status.success(), "kill -{signal} {pid}");
}

/// Files of iceoryx2 prefix `prefix` in /dev/shm and under the iceoryx2 root, except the
/// domain's persistent node counter (`*.global_mgmt`, iceoryx2's own, kept by design),
/// which this removes.
pub fn leftovers(prefix: &str) -> Vec<String> {
    let mut found = Vec::new();
    for dir in [PathBuf::from("/dev/shm"), PathBuf::from("/tmp/iceoryx2")] {
        walk(&dir, &mut |p| {
            let name = p
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            if name.starts_with(prefix) {
                if name.ends_with(".global_mgmt") {
                    let _ = std::fs::remove_file(p);
                } else {
                    found.push(p.display().to_string());
                }
            }
        });
    }
    found
}

fn walk(dir: &Path, f: &mut dyn FnMut(&Path)) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            walk(&p, f);
        } else {
            f(&p);
        }
    }
}

/// Simulates a drive with `roadprof simulate` into `dir/name.csv`.
pub fn simulate(dir: &Path, name: &str, scenario: &str, seed: u64) -> PathBuf {
    let out = dir.join(format!("{name}.csv"));
    let status = Command::new(roadprof())
        .args([
            "simulate",
            "--scenario",
            scenario,
            "--vehicle",
            "sedan",
            "--seed",
            &seed.to_string(),
            "--out",
        ])
        .arg(&out)
        .stderr(Stdio::null())
        .status()
        .unwrap();
    assert!(status.success());
    out
}

/// Offline replay of `drive` into `out`.
pub fn replay(drive: &Path, out: &Path) {
    let status = Command::new(roadprof())
        .arg("replay")
        .arg(drive)
        .args(["--vehicle", "sedan", "--out"])
        .arg(out)
        .stderr(Stdio::null())
        .status()
        .unwrap();
    assert!(status.success());
}

/// Keeps the header and the first `rows` data rows of a CSV, editing row `i` (0-based data
/// row) with `edit` (column name → new text).
pub fn edit_csv(src: &Path, dst: &Path, rows: usize, edit: &dyn Fn(usize, &str) -> Option<String>) {
    let text = std::fs::read_to_string(src).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap();
    let names: Vec<&str> = header.split(',').collect();
    let mut out = String::from(header);
    out.push('\n');
    for (i, line) in lines.take(rows).enumerate() {
        let fields: Vec<String> = line
            .split(',')
            .zip(&names)
            .map(|(v, n)| edit(i, n).unwrap_or_else(|| v.to_string()))
            .collect();
        out.push_str(&fields.join(","));
        out.push('\n');
    }
    std::fs::write(dst, out).unwrap();
}

/// Parses the number after `key` in `line` (e.g. `"12 lost"` with key `"lost"` → 12 is
/// taken from before the key when `before`).
pub fn number_before(line: &str, key: &str) -> u64 {
    let i = line
        .find(key)
        .unwrap_or_else(|| panic!("{key:?} not in {line:?}"));
    line[..i]
        .split_whitespace()
        .last()
        .and_then(|w| w.trim_matches(|c: char| !c.is_ascii_digit()).parse().ok())
        .unwrap_or_else(|| panic!("no number before {key:?} in {line:?}"))
}

/// Parses the number right after `key` in `line`.
pub fn number_after(line: &str, key: &str) -> u64 {
    let i = line
        .find(key)
        .unwrap_or_else(|| panic!("{key:?} not in {line:?}"));
    line[i + key.len()..]
        .split_whitespace()
        .next()
        .and_then(|w| w.trim_matches(|c: char| !c.is_ascii_digit()).parse().ok())
        .unwrap_or_else(|| panic!("no number after {key:?} in {line:?}"))
}

/// A loopback TCP port that was free a moment ago.
pub fn free_port() -> u16 {
    roadprof_gateway::testing::free_loopback_port().unwrap()
}

/// Writes a drive of several corners into `dst`: the first `rows` data rows of each
/// one-corner drive `(corner, src, rows)`, with a `corner` column, grouped by time.
pub fn merge_corners(parts: &[(&str, &Path, usize)], dst: &Path) {
    let texts: Vec<String> = parts
        .iter()
        .map(|(_, p, _)| std::fs::read_to_string(p).unwrap())
        .collect();
    let lines: Vec<Vec<&str>> = texts.iter().map(|t| t.lines().collect()).collect();
    let mut out = format!("{},corner\n", lines[0][0]);
    let longest = parts.iter().map(|p| p.2).max().unwrap_or(0);
    for k in 1..=longest {
        for ((corner, _, rows), l) in parts.iter().zip(&lines) {
            if k <= *rows {
                out.push_str(&format!("{},{corner}\n", l[k]));
            }
        }
    }
    std::fs::write(dst, out).unwrap();
}

/// The rows of `corner` in a CSV whose first column is `corner`, without that column (and
/// without the last `preview_z_r_m,vehicle_class` columns), after the header (also without them).
pub fn rows_of_corner(file: &Path, corner: &str) -> String {
    let text = std::fs::read_to_string(file).unwrap();
    let mut lines = text.lines();
    let (first, header) = lines.next().unwrap().split_once(',').unwrap();
    assert_eq!(first, "corner");
    let extra = header.ends_with(",preview_z_r_m,vehicle_class");
    let cut = |s: &str| -> String {
        if extra {
            let (head, _) = s.rsplit_once(',').unwrap();
            head.rsplit_once(',').unwrap().0.to_string()
        } else {
            s.to_string()
        }
    };
    let mut out = format!("{}\n", cut(header));
    for line in lines {
        let (c, rest) = line.split_once(',').unwrap();
        if c == corner {
            out.push_str(&cut(rest));
            out.push('\n');
        }
    }
    out
}

/// Runs `roadprof COMMAND DRIVE --vehicle sedan --out OUT` (`-` = standard output); returns
/// whether it succeeded and its standard error.
pub fn with_sedan(command: &str, drive: &Path, out: &Path) -> (bool, String) {
    let r = Command::new(roadprof())
        .arg(command)
        .arg(drive)
        .args(["--vehicle", "sedan", "--out"])
        .arg(out)
        .output()
        .unwrap();
    (
        r.status.success(),
        String::from_utf8_lossy(&r.stderr).into_owned(),
    )
}

/// `tap` options for a whole drive on `corners` corners.
pub fn whole_drive(corners: &str) -> [&str; 5] {
    ["--until-end", "--timeout", "120", "--corners", corners]
}

/// Starts `roadprof tap STREAM --out FILE EXTRA...` on the pipeline of test `id` and waits
/// until it is subscribed.
pub fn tap(stream: &str, out: &Path, extra: &[&str], id: &str) -> Proc {
    let mut a = vec![
        "tap".to_string(),
        stream.into(),
        "--out".into(),
        out.display().to_string(),
    ];
    a.extend(extra.iter().map(|s| s.to_string()));
    a.extend(ipc_args(id));
    let mut p = Proc::start(roadprof(), &a);
    p.wait_line("tap: subscribed", Duration::from_secs(60));
    p
}

/// Two first-order high-passes at `fc_hz` of a signal sampled at `fs_hz`.
pub fn high_pass(x: &[f64], fs_hz: f64, fc_hz: f64) -> Vec<f64> {
    let rc = 1.0 / (2.0 * std::f64::consts::PI * fc_hz);
    let a = rc / (rc + 1.0 / fs_hz);
    let mut x = x.to_vec();
    for _ in 0..2 {
        let mut y = vec![0.0; x.len()];
        for n in 1..x.len() {
            y[n] = a * (y[n - 1] + x[n] - x[n - 1]);
        }
        x = y;
    }
    x
}

/// NRMSE of `estimate` against `truth` above 1 Hz (200 Hz samples, both high-passed at 1 Hz,
/// the first 2 s left out).
pub fn nrmse_above_1hz(estimate: &[f64], truth: &[f64]) -> f64 {
    let (p, t) = (
        high_pass(estimate, 200.0, 1.0),
        high_pass(truth, 200.0, 1.0),
    );
    let skip = 400.min(t.len());
    let rms = |v: &mut dyn Iterator<Item = f64>| {
        let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x * x, n + 1));
        (s / n.max(1) as f64).sqrt()
    };
    let err = rms(&mut p[skip..].iter().zip(&t[skip..]).map(|(a, b)| a - b));
    err / rms(&mut t[skip..].iter().copied())
}

/// A CSV file as its header's column names and its rows of fields.
pub fn read_table(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let names = lines.next().unwrap().split(',').map(String::from).collect();
    let rows = lines
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    (names, rows)
}

/// One HTTP/1.1 request on a fresh connection: (status, body).
pub fn http(
    port: u16,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
    body: &str,
) -> (u16, String) {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    s.set_write_timeout(Some(Duration::from_secs(30))).unwrap();
    let mut req = format!(
        "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nConnection: close\r\nContent-Length: {}\r\n",
        body.len()
    );
    for (k, v) in headers {
        req.push_str(&format!("{k}: {v}\r\n"));
    }
    req.push_str("\r\n");
    s.write_all(req.as_bytes()).unwrap();
    // A server may answer (413) before reading an oversized body and close: ignore that.
    let _ = s.write_all(body.as_bytes());
    let mut raw = Vec::new();
    let _ = s.read_to_end(&mut raw);
    let text = String::from_utf8_lossy(&raw).into_owned();
    let status = text
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| panic!("no HTTP status in {text:?}"));
    let body = text
        .split_once("\r\n\r\n")
        .map_or("", |(_, b)| b)
        .to_string();
    (status, body)
}

/// Parses a JSON body (the body is shown when it is not JSON).
pub fn json(body: &str) -> serde_json::Value {
    serde_json::from_str(body).unwrap_or_else(|e| panic!("{e}: {body}"))
}

/// Polls `f` every 100 ms until it returns `Some`, at most `timeout`.
pub fn eventually<T>(what: &str, timeout: Duration, mut f: impl FnMut() -> Option<T>) -> T {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(x) = f() {
            return x;
        }
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The DOM of `http://127.0.0.1:<port>/` after headless Chromium ran its scripts (`extra`:
/// more Chromium flags, e.g. `--virtual-time-budget=MS` to let a page's fetches finish).
pub fn chromium_dom(dir: &Path, port: u16, timeout: Duration, extra: &[&str]) -> String {
    let profile = dir.join("chromium-profile");
    std::fs::create_dir_all(&profile).unwrap();
    let mut cmd = Command::new("chromium");
    cmd.args([
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--dump-dom",
    ])
    .args(extra)
    .arg(format!("--user-data-dir={}", profile.display()))
    .arg(format!("http://127.0.0.1:{port}/"))
    .stdout(Stdio::piped())
    .stderr(Stdio::null());
    let mut child = cmd.spawn().unwrap();
    let mut stdout = child.stdout.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut out = String::new();
        let _ = stdout.read_to_string(&mut out);
        out
    });
    let deadline = Instant::now() + timeout;
    while child.try_wait().unwrap().is_none() {
        if Instant::now() >= deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("chromium did not exit within {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    reader.join().unwrap()
}

/// Fails the test, naming the program and how to install it, unless `program args` runs.
pub fn require(program: &str, args: &[&str]) {
    let ok = Command::new(program)
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ok,
        "{program} {} does not run: install the test programs with .ci/install-test-deps.sh",
        args.join(" ")
    );
}

/// A 100 m segment heading north from `lat` at longitude `lon`.
pub fn northbound_segment(
    vehicle: &str,
    k: usize,
    lat: f64,
    lon: f64,
    class: roadprof_proto::WireClass,
    iri: f64,
) -> roadprof_proto::zenoh::SegmentMessage {
    let dlat = 100.0 / 111_195.0;
    roadprof_proto::zenoh::SegmentMessage {
        v: roadprof_proto::zenoh::WIRE_VERSION,
        vehicle: vehicle.into(),
        corner: roadprof_proto::Corner::FL,
        start_m: 100.0 * k as f64,
        end_m: 100.0 * (k + 1) as f64,
        t_start_s: 7.2 * k as f64,
        t_end_s: 7.2 * (k + 1) as f64,
        class: Some(class),
        gd_n0_m3: Some(2.56e-4),
        waviness: Some(2.0),
        iri_m_per_km: Some(iri),
        events: 0,
        lat_deg: Some(lat + dlat / 2.0),
        lon_deg: Some(lon),
        stamp_ns: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_nanos() as u64,
        start_lat_deg: Some(lat),
        start_lon_deg: Some(lon),
        end_lat_deg: Some(lat + dlat),
        end_lon_deg: Some(lon),
    }
}

/// The sum of a map's `dropped` counters over every reason, from its `/api/v1/stats`.
pub fn dropped_total(stats: &serde_json::Value) -> u64 {
    let reasons = stats["dropped"].as_object().expect("stats have `dropped`");
    reasons.values().map(|v| v.as_u64().unwrap_or(0)).sum()
}

/// A map's `GET /api/v1/stats`.
pub fn map_stats(port: u16) -> serde_json::Value {
    let (status, body) = http(port, "GET", "/api/v1/stats", &[], "");
    assert_eq!(status, 200, "{body}");
    json(&body)
}
