//! Scale bench of the fleet map, with real processes: for each fleet size, a fresh
//! `roadprof router` (TCP loopback), a fresh `roadprof map` connected to it, and
//! `roadprof fleet --vehicles N` driving for the given time; then the map's figures (reports/s,
//! publish→map delay), the CPU and memory of the map, the router and the fleet (from /proc),
//! and the map scored against the network's truth per tile.
//!
//! ```text
//! cargo build -p roadprof
//! cargo run -p roadprof-fleet --example fleet_scale -- --sizes 100,300,1000 --duration 60
//! ```
//!
//! Options: `--sizes N,N,…` (default 100,300,1000), `--duration S` (default 60), `--seed K`
//! (default 1), `--bin PATH` (default: the `roadprof` next to this example's directory, or
//! `$ROADPROF_BIN`), `--sessions K` (passed to the fleet: shared sessions, the fallback).

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

use roadprof_fleet::{Network, NetworkSpec, tile_truth};
use roadprof_map::tiles::Tile;
use serde_json::Value;

type Res<T> = Result<T, String>;

/// A process we started, its output lines collected.
struct Proc {
    name: String,
    child: Child,
    lines: Receiver<String>,
    log: Vec<String>,
}

impl Proc {
    fn start(name: &str, bin: &Path, args: &[String]) -> Res<Proc> {
        let mut child = Command::new(bin)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| format!("starting {name} ({}): {e}", bin.display()))?;
        let (tx, rx) = channel();
        if let Some(out) = child.stdout.take() {
            let tx = tx.clone();
            std::thread::spawn(move || {
                for l in BufReader::new(out).lines().map_while(Result::ok) {
                    let _ = tx.send(l);
                }
            });
        }
        if let Some(err) = child.stderr.take() {
            std::thread::spawn(move || {
                for l in BufReader::new(err).lines().map_while(Result::ok) {
                    let _ = tx.send(l);
                }
            });
        }
        Ok(Proc {
            name: name.to_string(),
            child,
            lines: rx,
            log: Vec::new(),
        })
    }

    fn pid(&self) -> u32 {
        self.child.id()
    }

    fn drain(&mut self) {
        while let Ok(l) = self.lines.try_recv() {
            self.log.push(l);
        }
    }

    fn wait_line(&mut self, needle: &str, timeout: Duration) -> Res<String> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(l) = self.log.iter().find(|l| l.contains(needle)) {
                return Ok(l.clone());
            }
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(l) => self.log.push(l),
                Err(_) => {
                    return Err(format!(
                        "{}: no line with {needle:?} within {timeout:?}; log:\n{}",
                        self.name,
                        self.log.join("\n")
                    ));
                }
            }
        }
    }

    fn exited(&mut self) -> Option<i32> {
        match self.child.try_wait() {
            Ok(Some(s)) => Some(s.code().unwrap_or(-1)),
            _ => None,
        }
    }

    /// SIGTERM, then wait (SIGKILL after 10 s).
    fn stop(&mut self) {
        if self.exited().is_some() {
            return;
        }
        let _ = Command::new("kill")
            .arg("-TERM")
            .arg(self.pid().to_string())
            .status();
        let deadline = Instant::now() + Duration::from_secs(10);
        while self.exited().is_none() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(50));
        }
        if self.exited().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
        self.drain();
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if self.exited().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// CPU time (utime + stime) of `pid`, s.
fn cpu_s(pid: u32, tick_hz: f64) -> f64 {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return f64::NAN;
    };
    // Fields after the command name (which may hold spaces) start at field 3.
    let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) else {
        return f64::NAN;
    };
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| {
        f.get(i)
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(f64::NAN)
    };
    // utime is field 14, stime 15 (1-based): 11 and 12 here.
    (ticks(11) + ticks(12)) / tick_hz
}

/// `VmRSS` and `VmHWM` of `pid`, MiB.
fn mem_mib(pid: u32) -> (f64, f64) {
    let Ok(status) = std::fs::read_to_string(format!("/proc/{pid}/status")) else {
        return (f64::NAN, f64::NAN);
    };
    let field = |name: &str| {
        status
            .lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse::<f64>().ok())
            .map_or(f64::NAN, |kib| kib / 1024.0)
    };
    (field("VmRSS:"), field("VmHWM:"))
}

fn clock_ticks() -> f64 {
    Command::new("getconf")
        .arg("CLK_TCK")
        .output()
        .ok()
        .and_then(|o| String::from_utf8_lossy(&o.stdout).trim().parse().ok())
        .unwrap_or(100.0)
}

fn free_port() -> Res<u16> {
    let l = TcpListener::bind("127.0.0.1:0").map_err(|e| format!("binding a free port: {e}"))?;
    l.local_addr()
        .map(|a| a.port())
        .map_err(|e| format!("free port: {e}"))
}

/// `GET path` on `127.0.0.1:port`, the body as JSON.
fn get_json(port: u16, path: &str) -> Res<Value> {
    let mut s = TcpStream::connect(("127.0.0.1", port)).map_err(|e| format!("GET {path}: {e}"))?;
    s.set_read_timeout(Some(Duration::from_secs(30)))
        .map_err(|e| format!("GET {path}: {e}"))?;
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nConnection: close\r\n\r\n"
    )
    .map_err(|e| format!("GET {path}: {e}"))?;
    let mut raw = Vec::new();
    s.read_to_end(&mut raw)
        .map_err(|e| format!("GET {path}: {e}"))?;
    let split = raw
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .ok_or_else(|| format!("GET {path}: no HTTP header"))?;
    let head = String::from_utf8_lossy(&raw[..split]).to_ascii_lowercase();
    if !head.starts_with("http/1.1 200") {
        return Err(format!(
            "GET {path}: {}",
            head.lines().next().unwrap_or_default()
        ));
    }
    let mut body = raw[split + 4..].to_vec();
    if head.contains("transfer-encoding: chunked") {
        let mut out = Vec::new();
        let mut rest = &body[..];
        while let Some(eol) = rest.windows(2).position(|w| w == b"\r\n") {
            let size = usize::from_str_radix(String::from_utf8_lossy(&rest[..eol]).trim(), 16)
                .map_err(|e| format!("GET {path}: chunk size: {e}"))?;
            if size == 0 || rest.len() < eol + 2 + size {
                break;
            }
            out.extend_from_slice(&rest[eol + 2..eol + 2 + size]);
            rest = &rest[(eol + 2 + size + 2).min(rest.len())..];
        }
        body = out;
    }
    serde_json::from_slice(&body).map_err(|e| format!("GET {path}: body: {e}"))
}

/// One size's figures.
#[derive(Debug, Default, Clone)]
struct Row {
    vehicles: usize,
    sessions: usize,
    open_s: f64,
    drive_s: f64,
    published: u64,
    segments_rx: u64,
    reports_rx: u64,
    dropped: String,
    delay_p50_ms: f64,
    delay_p99_ms: f64,
    /// (cpu s, rss MiB at end, hwm MiB) of map, router, fleet.
    map: (f64, f64, f64),
    router: (f64, f64, f64),
    fleet: (f64, f64, f64),
    tiles: usize,
    tiles3: usize,
    off_network: usize,
    class_agree: f64,
    iri_within: f64,
    /// IRI within 10 % on the tiles of one road only, %.
    iri_within_single: f64,
    /// Median relative IRI error over the scored tiles, %.
    iri_median_err: f64,
    /// Class misses in tiles holding more than one road (junctions) / in tiles of one road.
    miss_junction: usize,
    miss_single: usize,
    /// Of the misses elsewhere, those on a road whose nominal Gd(n0) is within
    /// [`NEAR_LIMIT_CLASSES`] of a class limit.
    miss_single_near_limit: usize,
    /// Scored tiles whose own Gd(n0) reads at least [`NEAR_LIMIT_CLASSES`] inside the band of
    /// their class (the map's `class_margin`), and of them those in the true class.
    tiles_clear: usize,
    agree_clear: usize,
}

struct Opts {
    sizes: Vec<usize>,
    duration: f64,
    seed: u64,
    bin: PathBuf,
    sessions: Option<usize>,
}

fn parse() -> Res<Opts> {
    let mut o = Opts {
        sizes: vec![100, 300, 1000],
        duration: 60.0,
        seed: 1,
        bin: std::env::var_os("ROADPROF_BIN").map_or_else(
            || {
                std::env::current_exe()
                    .ok()
                    .and_then(|p| {
                        p.parent()
                            .and_then(Path::parent)
                            .map(|d| d.join("roadprof"))
                    })
                    .unwrap_or_else(|| PathBuf::from("roadprof"))
            },
            PathBuf::from,
        ),
        sessions: None,
    };
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut v = || args.next().ok_or_else(|| format!("{a} needs a value"));
        match a.as_str() {
            "--sizes" => {
                o.sizes = v()?
                    .split(',')
                    .map(|s| s.trim().parse().map_err(|e| format!("--sizes {s}: {e}")))
                    .collect::<Res<_>>()?;
            }
            "--duration" => o.duration = v()?.parse().map_err(|e| format!("--duration: {e}"))?,
            "--seed" => o.seed = v()?.parse().map_err(|e| format!("--seed: {e}"))?,
            "--bin" => o.bin = PathBuf::from(v()?),
            "--sessions" => {
                o.sessions = Some(v()?.parse().map_err(|e| format!("--sessions: {e}"))?);
            }
            other => return Err(format!("unknown option {other}")),
        }
    }
    if !o.bin.is_file() {
        return Err(format!(
            "no roadprof binary at {} (cargo build -p roadprof, or --bin PATH)",
            o.bin.display()
        ));
    }
    Ok(o)
}

fn number_in(line: &str, after: &str) -> Option<f64> {
    let i = line.find(after)? + after.len();
    line[i..]
        .split(|c: char| !(c.is_ascii_digit() || c == '.'))
        .find(|s| !s.is_empty())?
        .parse()
        .ok()
}

/// How close to a class limit (class coordinate) a road's nominal Gd(n0) counts as near it.
const NEAR_LIMIT_CLASSES: f64 = 0.2;

fn run_size(
    o: &Opts,
    n: usize,
    network: &Network,
    truth: &BTreeMap<Tile, roadprof_fleet::TileTruth>,
) -> Res<Row> {
    let hz = clock_ticks();
    let rport = free_port()?;
    let hport = free_port()?;
    let ep = format!("tcp/127.0.0.1:{rport}");
    let store =
        std::env::temp_dir().join(format!("roadprof-fleet-bench-{}-{n}", std::process::id()));
    let _ = std::fs::remove_dir_all(&store);
    std::fs::create_dir_all(&store).map_err(|e| format!("{}: {e}", store.display()))?;
    let mut router = Proc::start(
        "router",
        &o.bin,
        &["router".into(), "--listen".into(), ep.clone()],
    )?;
    router.wait_line("listening on", Duration::from_secs(30))?;
    let mut map = Proc::start(
        "map",
        &o.bin,
        &[
            "map".into(),
            "--connect".into(),
            ep.clone(),
            "--http".into(),
            format!("127.0.0.1:{hport}"),
            "--store".into(),
            store.display().to_string(),
        ],
    )?;
    map.wait_line("map listening on", Duration::from_secs(30))?;
    let (map_cpu0, router_cpu0) = (cpu_s(map.pid(), hz), cpu_s(router.pid(), hz));
    let mut args = vec![
        "fleet".to_string(),
        "--vehicles".into(),
        n.to_string(),
        "--duration".into(),
        o.duration.to_string(),
        "--seed".into(),
        o.seed.to_string(),
        "--progress".into(),
        "10".into(),
        "--connect".into(),
        ep.clone(),
    ];
    if let Some(k) = o.sessions {
        args.extend(["--sessions".into(), k.min(n).to_string()]);
    }
    let mut fleet = Proc::start("fleet", &o.bin, &args)?;
    let mut fleet_cpu = f64::NAN;
    let mut fleet_mem = (f64::NAN, f64::NAN);
    let deadline = Instant::now() + Duration::from_secs_f64(o.duration * 3.0 + 300.0);
    while fleet.exited().is_none() {
        if Instant::now() > deadline {
            fleet.stop();
            return Err(format!(
                "fleet of {n} did not finish; log:\n{}",
                fleet.log.join("\n")
            ));
        }
        // The fleet's own figures just before it ends (its /proc goes when it exits).
        fleet_cpu = cpu_s(fleet.pid(), hz).max(if fleet_cpu.is_nan() { 0.0 } else { fleet_cpu });
        let m = mem_mib(fleet.pid());
        if !m.0.is_nan() {
            fleet_mem = m;
        }
        fleet.drain();
        std::thread::sleep(Duration::from_millis(500));
    }
    fleet.drain();
    let code = fleet.exited();
    let summary = fleet.wait_line(&format!("fleet: {n} vehicles"), Duration::from_secs(5))?;
    if code != Some(0) {
        return Err(format!("fleet exited {code:?}:\n{}", fleet.log.join("\n")));
    }
    // Let the last publications land.
    std::thread::sleep(Duration::from_secs(3));
    let map_cpu = cpu_s(map.pid(), hz) - map_cpu0;
    let router_cpu = cpu_s(router.pid(), hz) - router_cpu0;
    let map_mem = mem_mib(map.pid());
    let router_mem = mem_mib(router.pid());
    let stats = get_json(hport, "/api/v1/stats")?;
    let geo = get_json(hport, "/api/v1/map")?;
    map.stop();
    router.stop();
    let _ = std::fs::remove_dir_all(&store);

    let mut row = Row {
        vehicles: n,
        sessions: number_in(&summary, "on ").unwrap_or(f64::NAN) as usize,
        open_s: number_in(&summary, "opened in ").unwrap_or(f64::NAN),
        drive_s: number_in(&summary, "over ").unwrap_or(f64::NAN),
        published: number_in(&summary, "segments, ").unwrap_or(f64::NAN) as u64,
        segments_rx: stats["segments"].as_u64().unwrap_or(0),
        reports_rx: stats["reports"].as_u64().unwrap_or(0),
        dropped: stats["dropped"].to_string(),
        delay_p50_ms: stats["delay_ms"]["p50"].as_f64().unwrap_or(f64::NAN),
        delay_p99_ms: stats["delay_ms"]["p99"].as_f64().unwrap_or(f64::NAN),
        map: (map_cpu, map_mem.0, map_mem.1),
        router: (router_cpu, router_mem.0, router_mem.1),
        fleet: (fleet_cpu, fleet_mem.0, fleet_mem.1),
        ..Row::default()
    };
    let empty = Vec::new();
    let features = geo["features"].as_array().unwrap_or(&empty);
    let (mut agree, mut within) = (0usize, 0usize);
    let (mut single, mut within_single) = (0usize, 0usize);
    let mut iri_errors: Vec<f64> = Vec::new();
    for f in features {
        let p = &f["properties"];
        row.tiles += 1;
        let reports = p["reports"].as_u64().unwrap_or(0);
        if reports < 3 {
            continue;
        }
        let Some(tile) = p["tile"].as_str().and_then(|t| Tile::parse(t).ok()) else {
            continue;
        };
        let Some(t) = truth.get(&tile) else {
            row.off_network += 1;
            continue;
        };
        row.tiles3 += 1;
        let right = p["class"].as_str() == Some(t.class.letter().to_string().as_str());
        let clear = p["class_margin"]
            .as_f64()
            .is_some_and(|m| m >= NEAR_LIMIT_CLASSES);
        row.tiles_clear += usize::from(clear);
        row.agree_clear += usize::from(clear && right);
        if right {
            agree += 1;
        } else if t.roads.len() > 1 {
            row.miss_junction += 1;
        } else {
            row.miss_single += 1;
            let near = t
                .roads
                .first()
                .and_then(|&r| network.roads.get(r))
                .and_then(|r| r.class.margin(r.gd_n0_m3))
                .is_some_and(|m| m < NEAR_LIMIT_CLASSES);
            row.miss_single_near_limit += usize::from(near);
        }
        let one_road = t.roads.len() == 1;
        single += usize::from(one_road);
        if let Some(iri) = p["iri_m_per_km"].as_f64() {
            let err = (iri / t.iri_m_per_km - 1.0).abs();
            iri_errors.push(err);
            if err <= 0.10 {
                within += 1;
                within_single += usize::from(one_road);
            }
        }
    }
    let share = |k: usize| k as f64 / row.tiles3.max(1) as f64 * 100.0;
    row.class_agree = share(agree);
    row.iri_within = share(within);
    row.iri_within_single = within_single as f64 / single.max(1) as f64 * 100.0;
    iri_errors.sort_by(f64::total_cmp);
    row.iri_median_err = iri_errors
        .get(iri_errors.len() / 2)
        .map_or(f64::NAN, |e| e * 100.0);
    Ok(row)
}

fn main() {
    let o = match parse() {
        Ok(o) => o,
        Err(e) => {
            eprintln!("fleet_scale: {e}");
            std::process::exit(2);
        }
    };
    let network = match Network::generate(&NetworkSpec {
        seed: o.seed,
        ..NetworkSpec::default()
    }) {
        Ok(n) => n,
        Err(e) => {
            eprintln!("fleet_scale: {e}");
            std::process::exit(1);
        }
    };
    let truth = match tile_truth(&network) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("fleet_scale: {e}");
            std::process::exit(1);
        }
    };
    println!(
        "network seed {}: {} roads, {:.1} km, {} tiles; {} s per size; {}",
        o.seed,
        network.roads.len(),
        network.length_m() / 1000.0,
        truth.len(),
        o.duration,
        o.bin.display()
    );
    let mut rows = Vec::new();
    for &n in &o.sizes {
        eprintln!("fleet_scale: {n} vehicles …");
        match run_size(&o, n, &network, &truth) {
            Ok(r) => {
                eprintln!("{r:?}");
                rows.push(r);
            }
            Err(e) => {
                eprintln!("fleet_scale: {n} vehicles: {e}");
                std::process::exit(1);
            }
        }
    }
    println!();
    println!(
        "| vehicles | sessions | open s | published | map segments/s | map reports/s | delay p50 / p99 ms | map CPU % | map RSS / HWM MiB | router CPU % | router RSS / HWM MiB | fleet CPU % | fleet RSS MiB |"
    );
    println!("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for r in &rows {
        let wall = r.drive_s + r.open_s + 3.0;
        println!(
            "| {} | {} | {:.1} | {} | {:.1} | {:.1} | {:.1} / {:.1} | {:.1} | {:.0} / {:.0} | {:.1} | {:.0} / {:.0} | {:.1} | {:.0} |",
            r.vehicles,
            r.sessions,
            r.open_s,
            r.published,
            r.segments_rx as f64 / r.drive_s,
            r.reports_rx as f64 / r.drive_s,
            r.delay_p50_ms,
            r.delay_p99_ms,
            r.map.0 / wall * 100.0,
            r.map.1,
            r.map.2,
            r.router.0 / wall * 100.0,
            r.router.1,
            r.router.2,
            r.fleet.0 / (r.drive_s + r.open_s) * 100.0,
            r.fleet.2,
        );
    }
    println!();
    println!(
        "| vehicles | map tiles | tiles ≥ 3 reports on the network | off the network | class agreement % | class misses at junctions / elsewhere (of them near a limit) | tiles read clear of a limit: share / agreement % | IRI within 10 % (all / one-road tiles) | IRI median error % | dropped |"
    );
    println!("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|");
    for r in &rows {
        println!(
            "| {} | {} | {} | {} | {:.1} | {} / {} ({}) | {:.1} / {:.1} | {:.1} / {:.1} | {:.1} | {} |",
            r.vehicles,
            r.tiles,
            r.tiles3,
            r.off_network,
            r.class_agree,
            r.miss_junction,
            r.miss_single,
            r.miss_single_near_limit,
            r.tiles_clear as f64 / r.tiles3.max(1) as f64 * 100.0,
            r.agree_clear as f64 / r.tiles_clear.max(1) as f64 * 100.0,
            r.iri_within,
            r.iri_within_single,
            r.iri_median_err,
            r.dropped
        );
    }
    // Linear growth: CPU per received segment about constant; memory per added vehicle.
    println!();
    let first = rows.first().cloned();
    for r in &rows {
        let per = |cpu: f64, n: u64| cpu / (n.max(1) as f64) * 1e6;
        let growth = |now: f64, then: f64, f: &Row| {
            if r.vehicles > f.vehicles {
                format!(
                    "{:.0} KiB",
                    (now - then) * 1024.0 / (r.vehicles - f.vehicles) as f64
                )
            } else {
                String::from("-")
            }
        };
        let f = first.clone().unwrap_or_default();
        println!(
            "{} vehicles: map {:.0} µs CPU per segment, router {:.0} µs CPU per message; RSS per vehicle added since {}: map {}, router {}, fleet {}",
            r.vehicles,
            per(r.map.0, r.segments_rx),
            per(r.router.0, r.published),
            f.vehicles,
            growth(r.map.1, f.map.1, &f),
            growth(r.router.1, f.router.1, &f),
            growth(r.fleet.2, f.fleet.2, &f),
        );
    }
}
