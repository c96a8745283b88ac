//! `roadprof-acquisition`: publishes `CornerSample`s of 1–4 corners on
//! `roadprof/<vehicle>/samples`, from the built-in simulator or a drive CSV, and the car's
//! position fixes on `roadprof/<vehicle>/positions` (a CSV's `lat_deg,lon_deg` fixes; the
//! simulator's route at `[acquisition] gnss_hz`).
//!
//! ```text
//! roadprof-acquisition [--config roadprof.toml] [--source sim|csv:FILE] [--rate realtime|max|N]
//!                      [--duration S] [--vehicle-id ID] [--corners N] [--sample-rate HZ]
//! ```
//!
//! Pacing: `realtime` follows the drive's own time column, `N` publishes N samples per second
//! per corner, both against absolute deadlines on the monotonic clock (a late tick is caught
//! up, never accumulated as drift); `max` publishes as fast as the pipeline takes them (run
//! the pipeline with `--lossless` so nothing is dropped). Every channel is checked: NaN, inf
//! and out-of-range values are sent as 0 with their invalid bit set, and counted. At the end
//! of a finite drive an end-of-drive marker per corner lets the downstream stages flush their
//! look-ahead. A CSV error stops the source: the rows before it are flushed, the error is
//! printed with file:line, and the process exits with status 2 (not restarted by `up`).
//!
//! Exit status: 0 = drive done or stopped by SIGINT/SIGTERM; 2 = configuration or source error.

pub mod sim;

use std::time::{Duration, Instant};

use clap::Parser;
use roadprof_estimator::IsoClass;
use roadprof_estimator::drive::DriveSample;
use roadprof_estimator::sim::RouteDriver;
use roadprof_proto::{
    ChannelLimits, Corner, CornerSample, PositionFix, RoadEstimate, ServiceKind, heartbeat_state,
    names, position_flags,
};
use roadprof_service::config::{Rate, Source};
use roadprof_service::csv_io::{
    CsvError, DriveReader, csv_sample_rate, rate_for_drive, read_drive_corners,
};
use roadprof_service::wire;
use roadprof_service::{
    BootConfig, CommonArgs, ConfigError, Ended, Ipc, ServiceError, flow_of, log,
};

#[derive(Parser, Debug)]
#[command(
    name = "roadprof-acquisition",
    version,
    about = "roadprof acquisition service: publishes corner samples"
)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    #[command(flatten)]
    source: SourceArgs,
}

/// Where the samples come from and how fast: the options of the acquisition service, also
/// taken by `roadprof up` (which passes them on).
#[derive(clap::Args, Debug, Clone, Default)]
pub struct SourceArgs {
    /// Source: `sim` (default) or `csv:FILE`.
    #[arg(long)]
    pub source: Option<String>,
    /// Pacing: `realtime`, `max` (lossless, as fast as it goes) or samples per second per
    /// corner.
    #[arg(long)]
    pub rate: Option<String>,
    /// Simulated drive length, s (0 = endless).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Simulator seed.
    #[arg(long)]
    pub seed: Option<u64>,
}

impl SourceArgs {
    /// Writes the options given into `c` (the `[acquisition]` section).
    pub fn apply(&self, c: &mut BootConfig) {
        let a = &mut c.acquisition;
        if let Some(s) = &self.source {
            a.source = s.clone();
        }
        if let Some(r) = &self.rate {
            a.rate = r.clone();
        }
        if let Some(d) = self.duration {
            a.duration_s = d;
        }
        if let Some(s) = self.seed {
            a.seed = s;
        }
    }
}

/// Entry point of the `roadprof-acquisition` binary (and of `roadprof service acquisition`): parses
/// `argv` (program name first) and runs; returns the exit status.
pub fn cli_main<I: IntoIterator<Item = String>>(argv: I) -> i32 {
    roadprof_service::service_main::<Args, _>("roadprof-acquisition", None, argv, load, |c| run(&c))
}

fn load(args: &Args) -> Result<BootConfig, ServiceError> {
    let mut c = BootConfig::load(args.common.config.as_deref())?;
    args.common.apply(&mut c);
    args.source.apply(&mut c);
    c.validate()?;
    Ok(c)
}

/// Where the samples come from.
enum Samples {
    /// The simulator, and its route when it has position fixes (along the first corner).
    Sim(Box<sim::SimSource>, Option<RouteDriver>),
    /// One corner's recording, streamed; every configured corner gets its channels.
    Csv(Box<DriveReader<std::io::BufReader<std::fs::File>>>),
    /// A drive of several corners (a `corner` column), read whole: each configured corner gets
    /// its own rows, step by step.
    CsvCorners {
        drives: Vec<Vec<DriveSample>>,
        /// The first configured corner's fixes: (row index in its drive, lat, lon).
        fixes: std::collections::VecDeque<(usize, f64, f64)>,
        step: usize,
        path: std::path::PathBuf,
    },
}

impl Samples {
    /// Fills one sample per corner and marks the corners that still have one in `live`;
    /// `Ok(false)` once no corner has.
    ///
    /// `fix` is set to the car's position fix that comes with this step, if any.
    fn next(
        &mut self,
        out: &mut [DriveSample],
        live: &mut [bool],
        fix: &mut Option<(f64, f64)>,
    ) -> Result<bool, ServiceError> {
        *fix = None;
        match self {
            Samples::Sim(s, positions) => {
                live.fill(true);
                let more = s.next(out).map_err(ServiceError::Source)?;
                if more && let (Some(first), Some(route)) = (out.first(), positions.as_mut()) {
                    *fix = route.fix(first.m.t_s, first.m.v_mps);
                }
                Ok(more)
            }
            Samples::Csv(r) => match r.next_sample()? {
                Some(s) => {
                    out.fill(s);
                    live.fill(true);
                    *fix = r.position();
                    Ok(true)
                }
                None => Ok(false),
            },
            Samples::CsvCorners {
                drives,
                fixes,
                step,
                path,
            } => {
                let k = *step;
                *step += 1;
                while let Some((_, lat, lon)) = fixes.front().copied().filter(|f| f.0 <= k) {
                    fixes.pop_front();
                    *fix = Some((lat, lon));
                }
                let mut t_first: Option<(usize, f64)> = None;
                for (i, d) in drives.iter().enumerate() {
                    live[i] = k < d.len();
                    if !live[i] {
                        continue;
                    }
                    out[i] = d[k];
                    let t = d[k].m.t_s;
                    match t_first {
                        None => t_first = Some((i, t)),
                        // The corners of one step must share their time (the file's contract).
                        Some((j, t0)) if t != t0 => {
                            return Err(ServiceError::Source(format!(
                                "{}: row {} of corner {} has t_s = {t}, of corner {} t_s = {t0}: the corners of a drive must share t_s",
                                path.display(),
                                k + 1,
                                Corner::ALL[i].name(),
                                Corner::ALL[j].name(),
                            )));
                        }
                        Some(_) => {}
                    }
                }
                Ok(t_first.is_some())
            }
        }
    }
}

fn open_source(c: &BootConfig, corners: &[Corner]) -> Result<Samples, ServiceError> {
    let vehicle = c.vehicle()?;
    match c.source()? {
        Source::Sim => {
            let a = &c.acquisition;
            let tour = sim::TourSettings {
                segment_s: a.segment_s,
                classes: a
                    .classes
                    .iter()
                    .filter_map(|s| IsoClass::from_letter(s))
                    .collect(),
                speed_mps: sim::kmh(a.speed_kmh),
                seed: a.seed,
                noise: roadprof_service::parse_noise(&a.noise).map_err(|message| {
                    ConfigError::Invalid {
                        key: "acquisition.noise".into(),
                        message,
                    }
                })?,
                wheelbase_m: a.wheelbase_m,
                duration_s: a.duration_s,
            };
            let s = sim::SimSource::new(vehicle, tour, corners.to_vec())
                .map_err(ServiceError::Source)?;
            let invalid = |key: &str, e: roadprof_estimator::EstimatorError| ConfigError::Invalid {
                key: key.into(),
                message: e.to_string(),
            };
            let route = c.route().map_err(|e| invalid("acquisition.route", e))?;
            let positions = if a.gnss_hz > 0.0 {
                Some(
                    RouteDriver::new(route, a.gnss_hz)
                        .map_err(|e| invalid("acquisition.gnss_hz", e))?,
                )
            } else {
                None
            };
            log::info(&format!(
                "simulator: {} Hz, {} corners, {}",
                s.sample_rate_hz(),
                corners.len(),
                if a.duration_s > 0.0 {
                    format!("{} s", a.duration_s)
                } else {
                    "endless".to_string()
                }
            ));
            Ok(Samples::Sim(Box::new(s), positions))
        }
        Source::Csv(path) => {
            let r = DriveReader::open(&path)?;
            // The observer and classifier are built for the configured rate (they read it from
            // the same configuration): a drive at another rate is refused here, by name.
            if let Some(file_hz) = csv_sample_rate(&path)? {
                rate_for_drive(vehicle.sample_rate_hz, file_hz)
                    .map_err(|e| ServiceError::Source(format!("{}: {e}", path.display())))?;
            }
            log::info(&format!("csv source: {}", path.display()));
            if !r.has_corner_column() {
                return Ok(Samples::Csv(Box::new(r)));
            }
            let mut found = read_drive_corners(&path)?;
            let names = found.names();
            for line in found.early_ends() {
                log::warn(&format!("{}: {line}", path.display()));
            }
            // Every configured corner needs its own rows, and every corner of the file a
            // configured corner: nothing is replayed on a corner it was not recorded at.
            if found.drives.len() != corners.len() {
                return Err(ConfigError::Invalid {
                    key: "pipeline.corners".into(),
                    message: format!(
                        "{} has corners {names}, the pipeline runs {} ({}); set --corners to match",
                        path.display(),
                        corners.len(),
                        corner_list(corners)
                    ),
                }
                .into());
            }
            let mut drives = Vec::with_capacity(corners.len());
            let mut fixes = std::collections::VecDeque::new();
            for (i, c) in corners.iter().enumerate() {
                let (drive, drive_fixes) = found
                    .take_with_fixes(&path, Some(*c))
                    .map_err(CsvError::from)?;
                // The car's position comes with the first configured corner's rows.
                if i == 0 {
                    fixes = drive_fixes.into();
                }
                drives.push(drive.samples);
            }
            Ok(Samples::CsvCorners {
                drives,
                fixes,
                step: 0,
                path,
            })
        }
    }
}

/// `FL, FR, ...`.
fn corner_list(corners: &[Corner]) -> String {
    corners
        .iter()
        .map(|c| c.name())
        .collect::<Vec<_>>()
        .join(", ")
}

/// Absolute-deadline pacing on the monotonic clock.
struct Pacer {
    rate: Rate,
    start: Option<(Instant, f64)>,
    n: u64,
}

impl Pacer {
    /// When the sample at drive time `t_s` is due (None = now).
    fn deadline(&mut self, t_s: f64) -> Option<Instant> {
        let (start, t0) = *self.start.get_or_insert((Instant::now(), t_s));
        let offset_s = match self.rate {
            Rate::Max => return None,
            Rate::Realtime => t_s - t0,
            Rate::Hz(hz) => self.n as f64 / hz,
        };
        self.n += 1;
        Some(start + Duration::from_secs_f64(offset_s.max(0.0)))
    }
}

fn run(c: &BootConfig) -> Result<Ended, ServiceError> {
    let corners: Vec<Corner> = Corner::ALL[..c.pipeline.corners].to_vec();
    let mut source = open_source(c, &corners)?;
    let vid = &c.pipeline.vehicle_id;
    let ipc = Ipc::new(&c.iceoryx2, vid, "acquisition")?;
    for line in c.realtime.apply() {
        log::info(&line);
    }
    let mut publisher = ipc.publisher::<CornerSample>(&names::samples(vid), flow_of(c))?;
    let mut positions = ipc.publisher::<PositionFix>(&names::positions(vid), flow_of(c))?;
    let mut fix_seq = 0u64;
    let mut fix = None;
    let mut hb = ipc.heartbeat_publisher(ServiceKind::Acquisition, corners.len())?;
    // The observer's output, watched only to know when the end-of-drive has passed through it.
    let downstream = ipc.subscriber::<RoadEstimate>(&names::estimates(vid))?;
    let mut flushed = [false; roadprof_proto::MAX_CORNERS];
    let watch = |flushed: &mut [bool; roadprof_proto::MAX_CORNERS]| {
        let _ = downstream.drain(|e| {
            if e.is_end_of_drive()
                && let Some(f) = flushed.get_mut(usize::from(e.corner))
            {
                *f = true;
            }
        });
    };
    let _ = hb.publish();

    // Nothing is kept for late subscribers (history 0): wait for the observer.
    let wait_until = Instant::now() + Duration::from_secs_f64(c.acquisition.wait_for_subscriber_s);
    while publisher.subscribers() == 0 && Instant::now() < wait_until {
        if !ipc.sleep(Duration::from_millis(5)) {
            return Ok(Ended::Stopped);
        }
        let _ = hb.maybe_publish();
    }
    if publisher.subscribers() == 0 {
        log::warn("no subscriber on the samples yet; publishing anyway");
    }

    let rate = c.rate()?;
    let mut pacer = Pacer {
        rate,
        start: None,
        n: 0,
    };
    let limits = ChannelLimits::DEFAULT;
    let mut buf = vec![DriveSample::default(); corners.len()];
    let mut live = vec![true; corners.len()];
    let mut ended = [false; roadprof_proto::MAX_CORNERS];
    let mut seq = [0u64; roadprof_proto::MAX_CORNERS];
    let mut last_t_s = 0.0;
    let mut ticks = 0u64;
    let mut source_error = None;
    loop {
        match source.next(&mut buf, &mut live, &mut fix) {
            Ok(true) => {}
            Ok(false) => break,
            Err(e) => {
                source_error = Some(e);
                break;
            }
        }
        ticks += 1;
        let t_s = buf
            .iter()
            .zip(&live)
            .find_map(|(s, l)| l.then_some(s.m.t_s))
            .unwrap_or(last_t_s);
        if let Some(deadline) = pacer.deadline(t_s) {
            let now = Instant::now();
            if deadline > now && !ipc.sleep(deadline - now) {
                return Ok(Ended::Stopped);
            }
        } else if ticks.is_multiple_of(1024) && ipc.stop_requested() {
            return Ok(Ended::Stopped);
        }
        last_t_s = t_s;
        for ((corner, s), live) in corners.iter().zip(&buf).zip(&live) {
            let c = corner.index();
            if !live {
                // A corner whose recording ended before the others: its end-of-drive now, so
                // the stages downstream flush it; nothing more is sent for it.
                if !ended[c] {
                    ended[c] = true;
                    let mut m = CornerSample::end_of_drive(*corner, t_s);
                    m.seq = seq[c];
                    seq[c] += 1;
                    if publisher.send(m).is_ok() {
                        hb.beat.published[c] += 1;
                    }
                }
                continue;
            }
            let mut m = wire::corner_sample(*corner, s, &limits);
            m.seq = seq[c];
            seq[c] += 1;
            hb.beat.received[c] += 1;
            if m.invalid != 0 {
                hb.beat.invalid[c] += 1;
            }
            if publisher.send(m).is_ok() {
                hb.beat.published[c] += 1;
            }
        }
        let _ = publisher.flush();
        if let Some((lat_deg, lon_deg)) = fix {
            let _ = positions.send(PositionFix {
                seq: fix_seq,
                t_s,
                lat_deg,
                lon_deg,
                ..PositionFix::default()
            });
            fix_seq += 1;
            let _ = positions.flush();
        }
        hb.beat.publish_errors = publisher.errors();
        let _ = hb.maybe_publish();
        watch(&mut flushed);
    }
    // End of drive (also after a source error: the rows read so far are flushed downstream).
    for corner in corners.iter().filter(|c| !ended[c.index()]) {
        let c = corner.index();
        let mut m = CornerSample::end_of_drive(*corner, last_t_s);
        m.seq = seq[c];
        seq[c] += 1;
        if publisher.send(m).is_ok() {
            hb.beat.published[c] += 1;
        }
    }
    let _ = publisher.flush();
    let _ = positions.send(PositionFix {
        seq: fix_seq,
        t_s: last_t_s,
        flags: position_flags::END_OF_DRIVE,
        ..PositionFix::default()
    });
    let _ = positions.flush();
    // Stay until the observer has passed the marker on: it has then consumed every sample.
    flushed = [false; roadprof_proto::MAX_CORNERS];
    let drain_until = Instant::now() + Duration::from_secs_f64(c.acquisition.drain_timeout_s);
    loop {
        watch(&mut flushed);
        if corners.iter().all(|k| flushed[k.index()]) {
            break;
        }
        if Instant::now() >= drain_until {
            log::warn("the observer did not pass the end-of-drive on before the drain timeout");
            break;
        }
        if downstream.wait(Duration::from_millis(50)).is_err() || ipc.stop_requested() {
            break;
        }
        let _ = hb.maybe_publish();
    }
    let invalid: u64 = hb.beat.invalid.iter().sum();
    hb.beat.state = if source_error.is_some() {
        heartbeat_state::SOURCE_ERROR
    } else {
        heartbeat_state::DRIVE_DONE
    };
    let _ = hb.publish();
    // Each corner's count without its end-of-drive marker.
    let counts: Vec<u64> = corners
        .iter()
        .map(|c| seq[c.index()].saturating_sub(1))
        .collect();
    let published = if counts.iter().all(|n| *n == counts[0]) {
        format!("{} samples per corner", counts[0])
    } else {
        let each: Vec<String> = corners
            .iter()
            .zip(&counts)
            .map(|(c, n)| format!("{} {n}", c.name()))
            .collect();
        format!("samples {}", each.join(", "))
    };
    log::info(&format!(
        "published {published}; {invalid} with missing/out-of-range channels; {} failed sends",
        publisher.errors()
    ));
    match source_error {
        Some(e) => Err(e),
        None => Ok(Ended::DriveDone),
    }
}
