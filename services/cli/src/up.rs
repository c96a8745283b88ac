//! `roadprof up`: the whole pipeline as supervised child processes from one config file.
//!
//! - Starts the services of `[supervisor] services` in order (downstream first), each waited
//!   for until its first heartbeat, so nothing is published before its consumer listens.
//! - Service programs: `roadprof-<name>` in `[supervisor] bin_dir` when set (an installed
//!   deployment), otherwise this executable's hidden `roadprof service <name>` (the same build
//!   as `up`, so `cargo run -p roadprof -- up` works from a fresh clone and a stale binary in
//!   target/ is never used). Either way every service is its own process.
//! - A service that crashes (non-zero exit or killed by a signal) is restarted after a backoff
//!   (`restart_initial_ms`, doubling per crash in a row up to `restart_max_ms`, reset after
//!   `stable_after_s` of running). Exit status 2 means a permanent error (configuration, bad
//!   CSV): not restarted. A clean exit (0) is not a crash.
//! - On a terminal, a live status block: one line per corner (speed, class, Gd(n0), m_s, states,
//!   drops = `seq` gaps seen anywhere downstream of acquisition, invalid samples) under one line
//!   of service health, and with the vehicle service a line for the whole car (the fused class
//!   at the front axle, its distance and position). Children's log lines are printed above it.
//! - Ctrl-C / SIGTERM: SIGTERM to every child (acquisition first), SIGKILL after
//!   `stop_timeout_ms`, dead-node clean-up, then this process's node is dropped: nothing of
//!   the pipeline is left in shared memory.
//! - With a finite source (`--source csv:FILE`, or `--duration`) it exits once the acquisition
//!   has finished and every corner's end-of-drive state is out; `--rate max` runs the pipeline
//!   lossless (publishers wait for slow subscribers) so every sample goes through.

use std::io::{BufRead, BufReader, IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use clap::Args;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use iceoryx2_bb_posix::process::{Process, ProcessId};
use iceoryx2_bb_posix::signal::Signal;
use roadprof_acquisition::SourceArgs;
use roadprof_proto::{
    Corner, Heartbeat, MAX_CORNERS, RoadState, ServiceKind, VehicleState, heartbeat_state, names,
    vehicle_flags,
};
use roadprof_service::config::Rate;
use roadprof_service::csv_io::{count_corners, csv_sample_rate, rate_for_drive};
use roadprof_service::seq::SeqTracker;
use roadprof_service::{BootConfig, CommonArgs, Ipc};

/// `roadprof up` arguments.
#[derive(Debug, Args)]
pub struct UpArgs {
    #[command(flatten)]
    common: CommonArgs,
    #[command(flatten)]
    source: SourceArgs,
    /// No status block (log lines only).
    #[arg(long)]
    quiet: bool,
    /// Do not start the gateway (no network: no Zenoh, no HTTP).
    #[arg(long)]
    no_gateway: bool,
}

/// The resolved configuration plus the argument lists for the children.
struct Plan {
    config: BootConfig,
    /// Arguments every service gets (the config file and every override, resolved).
    common: Vec<String>,
    /// Extra arguments of the acquisition.
    acquisition: Vec<String>,
    /// Finite drive: exit when it is through.
    finite: bool,
}

fn plan(a: &UpArgs) -> Result<Plan> {
    let mut config = BootConfig::load(a.common.config.as_deref())?;
    a.common.apply(&mut config);
    a.source.apply(&mut config);
    // A drive CSV without a `corner` column is the recording of one corner: replay it on one
    // corner unless --corners says otherwise (copies on four corners only load the machine).
    // A drive of several corners runs on as many.
    if let Some(path) = a
        .source
        .source
        .as_deref()
        .and_then(|s| s.strip_prefix("csv:"))
        && a.common.corners.is_none()
    {
        config.pipeline.corners = count_corners(Path::new(path))?.unwrap_or(1);
    }
    // The estimators are designed for the rate the samples come at: a drive's own, unless one
    // was set, which must then be the drive's (a filter designed for another rate would read
    // every sample as late or early).
    if let Some(path) = a
        .source
        .source
        .as_deref()
        .and_then(|s| s.strip_prefix("csv:"))
        && let Some(file_hz) = csv_sample_rate(Path::new(path))?
    {
        config.pipeline.sample_rate_hz = rate_for_drive(config.pipeline.sample_rate_hz, file_hz)
            .map_err(|e| anyhow::anyhow!("{path}: {e}"))?;
    }
    if config.rate()? == Rate::Max {
        config.pipeline.lossless = true;
    }
    config.validate()?;
    let p = &config.pipeline;
    let resolved = CommonArgs {
        config: a.common.config.clone(),
        vehicle_id: Some(p.vehicle_id.clone()),
        iox_prefix: Some(config.iceoryx2.prefix.clone()).filter(|s| !s.is_empty()),
        iox_root: Some(config.iceoryx2.root_path.clone()).filter(|s| !s.is_empty()),
        vehicle: Some(p.vehicle.clone()),
        corners: Some(p.corners),
        sample_rate: Some(p.sample_rate_hz),
        lossless: p.lossless,
        rt_priority: Some(config.realtime.priority).filter(|p| *p > 0),
        cpus: Some(config.realtime.cpus.clone()).filter(|c| !c.is_empty()),
        lock_memory: config.realtime.lock_memory,
        busy_poll: config.realtime.busy_poll,
        design_cache: Some(p.design_cache.clone()).filter(|d| !d.is_empty()),
    };
    let acq = &config.acquisition;
    let acquisition = vec![
        "--source".into(),
        acq.source.clone(),
        "--rate".into(),
        acq.rate.clone(),
        "--duration".into(),
        acq.duration_s.to_string(),
        "--seed".into(),
        acq.seed.to_string(),
    ];
    let finite = config.source()? != roadprof_service::config::Source::Sim || acq.duration_s > 0.0;
    Ok(Plan {
        common: resolved.to_args(),
        acquisition,
        finite,
        config,
    })
}

/// How to start one service.
fn program_for(name: &str, bin_dir: &str) -> Result<(PathBuf, Vec<String>)> {
    let exe = std::env::current_exe().context("cannot find the roadprof executable")?;
    let file = format!("roadprof-{name}{}", std::env::consts::EXE_SUFFIX);
    if !bin_dir.is_empty() {
        let p = Path::new(bin_dir).join(&file);
        if !p.is_file() {
            bail!("[supervisor] bin_dir: {} does not exist", p.display());
        }
        return Ok((p, vec![]));
    }
    // Without an explicit bin_dir, this very executable runs the service: it is the same build
    // as `up` itself, so a stale `roadprof-<name>` left in target/ can never be picked up.
    Ok((exe, vec!["service".into(), name.into()]))
}

/// One supervised child.
struct Supervised {
    name: String,
    kind: ServiceKind,
    program: PathBuf,
    args: Vec<String>,
    child: Option<Child>,
    started: Instant,
    crashes_in_row: u32,
    restart_at: Option<Instant>,
    restarts: u64,
    /// Finished for good (clean exit, or permanent error with its status).
    finished: Option<ExitStatus>,
    last_beat: Option<Heartbeat>,
}

fn kind_of(name: &str) -> ServiceKind {
    match name {
        "acquisition" => ServiceKind::Acquisition,
        "observer" => ServiceKind::Observer,
        "classifier" => ServiceKind::Classifier,
        "vehicle" => ServiceKind::Vehicle,
        _ => ServiceKind::Gateway,
    }
}

fn describe(status: &ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exit status {c}"),
        (None, Some(s)) => format!("killed by signal {s}"),
        _ => "ended".into(),
    }
}

impl Supervised {
    fn spawn(&mut self, log: &Sender<String>) -> Result<()> {
        let mut child = Command::new(&self.program)
            .args(&self.args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .with_context(|| format!("cannot start {}", self.program.display()))?;
        if let Some(err) = child.stderr.take() {
            let tx = log.clone();
            std::thread::spawn(move || {
                for line in BufReader::new(err).lines().map_while(Result::ok) {
                    if tx.send(line).is_err() {
                        break;
                    }
                }
            });
        }
        self.child = Some(child);
        self.started = Instant::now();
        self.restart_at = None;
        Ok(())
    }

    fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(Child::id)
    }

    fn terminate(&self) {
        if let Some(pid) = self.pid() {
            let _ = Process::from_pid(ProcessId::new(pid as _)).send_signal(Signal::Terminate);
        }
    }
}

/// What `up` knows about one corner.
#[derive(Debug, Clone, Copy, Default)]
struct CornerView {
    states: u64,
    last: Option<RoadState>,
    ended: bool,
}

fn status_lines(
    corners: &[CornerView],
    car: Option<&VehicleState>,
    tracker: &SeqTracker,
    services: &[Supervised],
    vehicle: &str,
) -> Vec<String> {
    let mut lines = Vec::new();
    let health: Vec<String> = services
        .iter()
        .map(|s| {
            let state = if s.finished.is_some() {
                "done"
            } else if s.child.is_none() && s.restart_at.is_none() {
                "stopped"
            } else if s.child.is_none() {
                "restarting"
            } else {
                match s.last_beat.map(|b| b.state) {
                    Some(heartbeat_state::SOURCE_ERROR) => "source error",
                    Some(heartbeat_state::DRIVE_DONE) => "drive done",
                    Some(_) => "up",
                    None => "starting",
                }
            };
            if s.restarts > 0 {
                format!("{} {state} ({} restarts)", s.name, s.restarts)
            } else {
                format!("{} {state}", s.name)
            }
        })
        .collect();
    lines.push(format!("roadprof up [{vehicle}]  {}", health.join(" | ")));
    let beat = |k: ServiceKind| {
        services
            .iter()
            .find(|s| s.kind == k)
            .and_then(|s| s.last_beat)
    };
    let acq = beat(ServiceKind::Acquisition);
    let obs = beat(ServiceKind::Observer);
    let cls = beat(ServiceKind::Classifier);
    for (i, view) in corners.iter().enumerate() {
        let corner = Corner::ALL[i];
        let drops = tracker.lost[i] + obs.map_or(0, |b| b.lost[i]) + cls.map_or(0, |b| b.lost[i]);
        let invalid = acq.map_or(0, |b| b.invalid[i]);
        let line = match view.last {
            Some(s) => {
                let class = s.class().map_or('-', |c| c.letter());
                format!(
                    "  {}  v {:6.1} km/h  class {class}  Gd {:9.3e} m³  m_s {:5.0} kg  k_t {:4.0} kN/m  {:8.0} m  states {:9}  drops {:6}  invalid {:6}",
                    corner.name(),
                    s.v_mps * 3.6,
                    s.gd_n0_m3,
                    s.m_s_kg,
                    s.k_t_n_per_m / 1000.0,
                    s.distance_m,
                    view.states,
                    drops,
                    invalid
                )
            }
            None => format!("  {}  waiting for states", corner.name()),
        };
        lines.push(line);
    }
    if let Some(v) = car {
        lines.push(car_line(v));
    }
    lines
}

/// The whole car's line: the fused class at the front axle and where the car is.
fn car_line(v: &VehicleState) -> String {
    let decided = v.flags & vehicle_flags::CLASS != 0;
    let class = v.class().filter(|_| decided).map_or('-', |c| c.letter());
    let gd = if decided {
        format!("{:9.3e} m³", v.gd_n0_m3)
    } else {
        format!("{:>12}", "-")
    };
    let place = if v.flags & vehicle_flags::POSITION != 0 {
        format!(
            "{:.5}°{} {:.5}°{}",
            v.lat_deg.abs(),
            if v.lat_deg < 0.0 { 'S' } else { 'N' },
            v.lon_deg.abs(),
            if v.lon_deg < 0.0 { 'W' } else { 'E' }
        )
    } else {
        "no position".to_string()
    };
    format!(
        "  car v {:6.1} km/h  class {class}  Gd {gd}  {:8.0} m  {place}  ({} corners{})",
        v.v_mps * 3.6,
        v.distance_m,
        v.corners.count_ones(),
        if v.flags & vehicle_flags::REAR_CONFIRMED != 0 {
            ", rear confirmed"
        } else {
            ""
        }
    )
}

/// The gateway's page address from `[gateway.http] listen` (the gateway's default otherwise;
/// with port 0 the gateway's own log line has the port it got).
fn page_address(c: &BootConfig) -> String {
    let listen = c
        .gateway
        .get("http")
        .and_then(|h| h.get("listen"))
        .and_then(|l| l.as_str())
        .unwrap_or(roadprof_gateway::config::DEFAULT_HTTP_LISTEN);
    format!("http://{listen}/")
}

/// Runs `roadprof up`.
pub fn cmd_up(a: &UpArgs) -> Result<()> {
    let plan = plan(a)?;
    let c = &plan.config;
    let sup = &c.supervisor;
    let vid = &c.pipeline.vehicle_id;
    let ncorners = c.pipeline.corners;
    let ipc = Ipc::new(&c.iceoryx2, vid, &format!("up-{}", std::process::id()))?;
    let states = ipc.subscriber::<RoadState>(&names::states(vid))?;
    let car_states = ipc.subscriber::<VehicleState>(&names::vehicle(vid))?;
    let beats = ipc.heartbeat_subscriber()?;

    let mut services = Vec::new();
    for name in &sup.services {
        if a.no_gateway && name == "gateway" {
            continue;
        }
        // The whole car needs two corners at least.
        if name == "vehicle" && ncorners < 2 {
            continue;
        }
        let (program, mut args) = match program_for(name, &sup.bin_dir) {
            Ok(x) => x,
            Err(e) if name == "gateway" => {
                eprintln!("roadprof up: gateway not available ({e}); running without it");
                continue;
            }
            Err(e) => return Err(e),
        };
        args.extend(plan.common.iter().cloned());
        if name == "acquisition" {
            args.extend(plan.acquisition.iter().cloned());
        }
        services.push(Supervised {
            name: name.clone(),
            kind: kind_of(name),
            program,
            args,
            child: None,
            started: Instant::now(),
            crashes_in_row: 0,
            restart_at: None,
            restarts: 0,
            finished: None,
            last_beat: None,
        });
    }
    let (log_tx, log_rx) = channel::<String>();
    let terminal = std::io::stderr().is_terminal() && !a.quiet;

    let mut corners = [CornerView::default(); MAX_CORNERS];
    let mut car: Option<VehicleState> = None;
    let mut tracker = SeqTracker::default();
    let record_beat = |services: &mut [Supervised], b: &Heartbeat| {
        if let Some(s) = services
            .iter_mut()
            .find(|s| s.kind as u8 == b.service && s.pid() == Some(b.pid))
        {
            s.last_beat = Some(*b);
        }
    };

    // Start in order; each must say it is up (first heartbeat) before the next starts.
    let start_timeout = Duration::from_secs_f64(sup.start_timeout_s);
    let mut i = 0;
    while i < services.len() {
        services[i].spawn(&log_tx)?;
        let deadline = Instant::now() + start_timeout;
        loop {
            let _ = beats.drain(|b| record_beat(&mut services, b));
            print_logs(&log_rx, false, 0);
            if services[i].last_beat.is_some() {
                break;
            }
            if let Some(status) = services[i]
                .child
                .as_mut()
                .and_then(|ch| ch.try_wait().ok().flatten())
            {
                // The pipeline runs without its network edge (e.g. its port is taken).
                if services[i].kind == ServiceKind::Gateway {
                    print_logs(&log_rx, true, 100);
                    eprintln!(
                        "roadprof up: gateway failed to start ({}); running without it",
                        describe(&status)
                    );
                    services.remove(i);
                    break;
                }
                stop_all(&mut services, sup.stop_timeout_ms, &ipc);
                print_logs(&log_rx, false, 0);
                bail!(
                    "{} failed to start: {}",
                    services[i].name,
                    describe(&status)
                );
            }
            if Instant::now() >= deadline || ipc.stop_requested() {
                stop_all(&mut services, sup.stop_timeout_ms, &ipc);
                print_logs(&log_rx, false, 0);
                if ipc.stop_requested() {
                    return Ok(());
                }
                bail!(
                    "{} sent no heartbeat within {:.0} s",
                    services[i].name,
                    sup.start_timeout_s
                );
            }
            let _ = beats.wait(Duration::from_millis(20));
        }
        if services.get(i).is_some_and(|s| s.last_beat.is_some()) {
            i += 1;
        }
    }
    eprintln!(
        "roadprof up: {} running for vehicle '{vid}' ({} corners, source {}, rate {}); Ctrl-C stops",
        services
            .iter()
            .map(|s| s.name.as_str())
            .collect::<Vec<_>>()
            .join(", "),
        ncorners,
        c.acquisition.source,
        c.acquisition.rate
    );
    if services.iter().any(|s| s.kind == ServiceKind::Gateway) {
        eprintln!("roadprof up: live page {}", page_address(c));
    }

    let waitset = ipc.waitset()?;
    // Live, the states are read on the status tick (the 1 s buffers hold far more than a
    // tick's worth), so `up` does not wake with every sample; lossless, a full buffer would
    // hold the classifier back, so `up` reads them as they come.
    let _states_guards = if c.pipeline.lossless {
        Some((
            waitset
                .attach_notification(states.listener())
                .map_err(|e| anyhow!("attach states: {e:?}"))?,
            waitset
                .attach_notification(car_states.listener())
                .map_err(|e| anyhow!("attach vehicle: {e:?}"))?,
        ))
    } else {
        None
    };
    let beats_guard = waitset
        .attach_notification(beats.listener())
        .map_err(|e| anyhow!("attach heartbeats: {e:?}"))?;
    let _tick = waitset
        .attach_interval(Duration::from_millis(sup.status_period_ms))
        .map_err(|e| anyhow!("attach interval: {e:?}"))?;

    let mut drawn = 0usize;
    let mut last_draw = Instant::now();
    let mut last_plain = Instant::now();
    let mut acquisition_done_at: Option<Instant> = None;
    let mut failure: Option<String> = None;
    let drain_timeout = Duration::from_secs_f64(c.acquisition.drain_timeout_s);
    loop {
        let result = waitset.wait_and_process_once_with_timeout(
            |id| {
                if id.has_event_from(&beats_guard) {
                    let _ = beats.drain(|b| record_beat(&mut services, b));
                }
                CallbackProgression::Continue
            },
            Duration::from_millis(sup.status_period_ms),
        );
        let _ = states.drain(|s| {
            let Ok(corner) = Corner::try_from(s.corner) else {
                return;
            };
            let v = &mut corners[corner.index()];
            tracker.observe(corner.index(), s.seq);
            if s.is_end_of_drive() {
                v.ended = true;
            } else {
                v.states += 1;
                v.last = Some(*s);
            }
        });
        let _ = car_states.drain(|s| {
            if !s.is_end_of_drive() {
                car = Some(*s);
            }
        });
        let signalled = matches!(
            result,
            Ok(WaitSetRunResult::TerminationRequest) | Ok(WaitSetRunResult::Interrupt)
        ) || ipc.stop_requested();
        if signalled {
            break;
        }
        // Children: exits, restarts.
        let now = Instant::now();
        let mut events = Vec::new();
        for s in services.iter_mut() {
            if s.finished.is_some() {
                continue;
            }
            if let Some(status) = s.child.as_mut().and_then(|ch| ch.try_wait().ok().flatten()) {
                s.child = None;
                let permanent = status.code() == Some(2);
                if status.success() || permanent {
                    s.finished = Some(status);
                    if s.kind == ServiceKind::Acquisition {
                        acquisition_done_at = Some(now);
                        if permanent {
                            failure =
                                Some("the acquisition stopped on an error (see above)".into());
                        }
                    } else if permanent {
                        failure = Some(format!("{} stopped on a permanent error", s.name));
                    }
                    events.push(format!(
                        "roadprof up: {} ended ({})",
                        s.name,
                        describe(&status)
                    ));
                    continue;
                }
                if s.started.elapsed() >= Duration::from_secs_f64(sup.stable_after_s) {
                    s.crashes_in_row = 0;
                }
                let delay =
                    (sup.restart_initial_ms << s.crashes_in_row.min(16)).min(sup.restart_max_ms);
                s.crashes_in_row += 1;
                s.restart_at = Some(now + Duration::from_millis(delay));
                events.push(format!(
                    "roadprof up: {} crashed ({}); restarting in {delay} ms",
                    s.name,
                    describe(&status)
                ));
            }
            if s.child.is_none() && s.restart_at.is_some_and(|t| now >= t) {
                s.last_beat = None;
                match s.spawn(&log_tx) {
                    Ok(()) => {
                        s.restarts += 1;
                        events.push(format!(
                            "roadprof up: {} restarted (pid {})",
                            s.name,
                            s.pid().unwrap_or(0)
                        ));
                    }
                    Err(e) => events.push(format!("roadprof up: {} restart failed: {e:#}", s.name)),
                }
            }
        }
        // A restart must come within its delay, not the next status tick.
        let next_restart = services.iter().filter_map(|s| s.restart_at).min();
        // Output: clear the block, print logs and events, redraw (at most once per period).
        let period = Duration::from_millis(sup.status_period_ms);
        let redraw = !events.is_empty() || last_draw.elapsed() >= period;
        if redraw {
            last_draw = Instant::now();
        }
        if redraw && terminal {
            clear_block(drawn);
            drawn = 0;
        }
        if redraw || !terminal {
            print_logs(&log_rx, false, 0);
        }
        for e in &events {
            eprintln!("{e}");
        }
        if redraw && !a.quiet {
            let lines = status_lines(&corners[..ncorners], car.as_ref(), &tracker, &services, vid);
            if terminal {
                let mut err = std::io::stderr().lock();
                for l in &lines {
                    let _ = writeln!(err, "{l}");
                }
                drawn = lines.len();
            } else if last_plain.elapsed() >= Duration::from_secs(5) {
                for l in &lines {
                    eprintln!("{l}");
                }
                last_plain = Instant::now();
            }
        }
        // Finite drive through?
        if let Some(t) = acquisition_done_at {
            let all_ended = corners[..ncorners].iter().all(|v| v.ended);
            if all_ended && (plan.finite || failure.is_some())
                || now.duration_since(t) >= drain_timeout
            {
                if !all_ended {
                    failure.get_or_insert("the pipeline did not drain before the timeout".into());
                }
                break;
            }
        }
        if let Some(t) = next_restart {
            let wait = t.saturating_duration_since(Instant::now());
            if wait < Duration::from_millis(sup.status_period_ms) && !ipc.sleep(wait) {
                break;
            }
        }
    }
    if terminal {
        clear_block(drawn);
    }
    stop_all(&mut services, sup.stop_timeout_ms, &ipc);
    print_logs(&log_rx, true, 200);
    let _ = beats.drain(|b| record_beat(&mut services, b));
    for l in status_lines(&corners[..ncorners], car.as_ref(), &tracker, &services, vid) {
        eprintln!("{l}");
    }
    let total_drops: u64 = (0..ncorners).map(|i| tracker.lost[i]).sum();
    let restarts: u64 = services.iter().map(|s| s.restarts).sum();
    eprintln!(
        "roadprof up: stopped; states {}; state seq gaps {total_drops}; restarts {restarts}",
        corners[..ncorners].iter().map(|v| v.states).sum::<u64>()
    );
    match failure {
        Some(f) => Err(anyhow!(f)),
        None => Ok(()),
    }
}

/// Moves the cursor up over the status block and clears it.
fn clear_block(lines: usize) {
    if lines > 0 {
        let mut err = std::io::stderr().lock();
        let _ = write!(err, "\x1b[{lines}A\x1b[J");
    }
}

/// Prints the children's log lines received so far (`linger`: keep reading up to `ms`).
fn print_logs(rx: &Receiver<String>, linger: bool, ms: u64) {
    let deadline = Instant::now() + Duration::from_millis(ms);
    loop {
        match rx.try_recv() {
            Ok(line) => eprintln!("{line}"),
            Err(_) if linger && Instant::now() < deadline => {
                std::thread::sleep(Duration::from_millis(10));
            }
            Err(_) => return,
        }
    }
}

/// SIGTERM to every running child (acquisition first, i.e. reverse start order), SIGKILL
/// after the timeout, then removal of whatever a killed child left.
fn stop_all(services: &mut [Supervised], timeout_ms: u64, ipc: &Ipc) {
    let mut killed = false;
    for s in services.iter_mut().rev() {
        s.terminate();
        let Some(mut child) = s.child.take() else {
            continue;
        };
        let deadline = Instant::now() + Duration::from_millis(timeout_ms);
        loop {
            match child.try_wait() {
                Ok(Some(_)) => break,
                Ok(None) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(5))
                }
                _ => {
                    eprintln!(
                        "roadprof up: {} did not stop in {timeout_ms} ms; killing it",
                        s.name
                    );
                    let _ = child.kill();
                    let _ = child.wait();
                    killed = true;
                    break;
                }
            }
        }
    }
    if killed {
        let _ = ipc.node().try_cleanup_dead_nodes();
    }
}

/// `roadprof service <name> [ARGS]` (hidden).
#[derive(Debug, Args)]
pub struct ServiceArgs {
    /// acquisition, observer, classifier, gateway or vehicle.
    name: String,
    /// The service's own arguments.
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    args: Vec<String>,
}

/// Runs one service in this process and exits with its status.
pub fn run_service(a: ServiceArgs) -> Result<()> {
    let argv = std::iter::once(format!("roadprof-{}", a.name)).chain(a.args);
    let code = match a.name.as_str() {
        "acquisition" => roadprof_acquisition::cli_main(argv),
        "observer" => roadprof_observer::cli_main(argv),
        "classifier" => roadprof_classifier::cli_main(argv),
        "gateway" => roadprof_gateway::cli::cli_main(argv),
        "vehicle" => roadprof_vehicle::cli_main(argv),
        other => {
            bail!(
                "unknown service '{other}'; valid: {}",
                roadprof_service::config::SERVICES.join(", ")
            )
        }
    };
    std::process::exit(code);
}
