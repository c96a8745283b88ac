//! `roadprof tap samples|estimates|states`: subscribe to a running pipeline and print or write
//! its messages as CSV.
//!
//! - `states`: `corner`, then the estimate-CSV columns written by the same writer as
//!   `roadprof replay`, so a drive pushed through the services and tapped here gives `replay`'s
//!   bytes after the first column (use `--corner` to pick one corner when several run).
//! - `samples` are written in the drive-CSV columns (a flagged channel as `nan`), plus
//!   `corner,seq,invalid`: a tapped corner can be replayed offline.
//! - `estimates`: `corner,seq,t_s,v_mps,z_r_hat_m,valid,latency_us`.
//! - `preview` (the vehicle service's rear-axle preview): one row per known point,
//!   `corner,seq,t_s,t_ns,v_mps,distance_m,x_m,z_r_m,eta_s,standing` (`x_m` on the rear wheel's
//!   odometer, `eta_s` after `t_s`, empty while standing; `t_ns` is the publish time).
//! - `vehicle`: `corner,seq,t_s,t_ns,v_mps,distance_m,class,gd_n0_m3,corners,rear_confirmed,lat_deg,lon_deg` (the front axle's position, empty without fixes)
//!   (`corners` the bit mask of the corners fused).
//! - `segments`: the segments CSV of `roadprof segments`.
//!
//! `samples` rows end with the publish time `t_ns` (CLOCK_MONOTONIC, ns) besides.
//!
//! Waits on the subscriber's wake-up event (no polling); exits after `--count` messages, at
//! the end of the drive (`--until-end`), after `--timeout` seconds without a message, or on
//! Ctrl-C. End-of-drive markers are not rows. Lost messages (`seq` gaps) are counted and
//! reported on exit.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use clap::{Args, ValueEnum};
use roadprof_proto::{
    Corner, CornerSample, PREVIEW_POINTS, RearPreview, RoadEstimate, RoadState, SegmentRecord,
    VehicleState, names, preview_flags, vehicle_flags,
};
use roadprof_service::csv_io::{EstimateWriter, Numbers, push_drive_row, push_number};
use roadprof_service::ipc::{DataSubscriber, Message};
use roadprof_service::seq::SeqTracker;
use roadprof_service::{CommonArgs, Ipc, wire};

use crate::segments::{SEGMENT_HEADER, push_segment};

/// Which stream to tap.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Stream {
    /// `roadprof/<vehicle>/samples`.
    Samples,
    /// `roadprof/<vehicle>/estimates`.
    Estimates,
    /// `roadprof/<vehicle>/states`.
    States,
    /// `roadprof/<vehicle>/preview`.
    Preview,
    /// `roadprof/<vehicle>/vehicle`.
    Vehicle,
    /// `roadprof/<vehicle>/segments`.
    Segments,
}

/// `roadprof tap` arguments.
#[derive(Debug, Args)]
pub struct TapArgs {
    /// Stream to tap.
    #[arg(value_enum)]
    stream: Stream,
    /// Exit after this many messages (end-of-drive markers not counted).
    #[arg(long)]
    count: Option<u64>,
    /// Write CSV here instead of standard output.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Only this corner (FL, FR, RL, RR).
    #[arg(long)]
    corner: Option<String>,
    /// Exit once every tapped corner has sent its end-of-drive marker.
    #[arg(long)]
    until_end: bool,
    /// Also measure latency (estimates: acquisition → observer publish; states: acquisition →
    /// classifier publish) and print p50/p99/max on exit.
    #[arg(long)]
    latency: bool,
    /// Exit with an error after this many seconds without a message (0 = wait for ever).
    #[arg(long, default_value_t = 0.0)]
    timeout: f64,
    #[command(flatten)]
    common: CommonArgs,
}

/// Rows out.
enum Sink {
    States(Box<EstimateWriter<BufWriter<Box<dyn Write>>>>),
    Plain(BufWriter<Box<dyn Write>>, Numbers, String),
}

impl Sink {
    fn row_sample(&mut self, corner: Corner, s: &CornerSample) -> std::io::Result<()> {
        let Sink::Plain(out, buf, line) = self else {
            return Ok(());
        };
        line.clear();
        push_drive_row(line, buf, &wire::drive_sample(s));
        line.push_str(&format!(
            ",{},{},{},{}\n",
            corner.name(),
            s.seq,
            s.invalid,
            s.t_ns
        ));
        out.write_all(line.as_bytes())
    }

    fn row_estimate(&mut self, corner: Corner, e: &RoadEstimate) -> std::io::Result<()> {
        let Sink::Plain(out, buf, line) = self else {
            return Ok(());
        };
        line.clear();
        let a = wire::aligned_road(e);
        line.push_str(&format!("{},{},", corner.name(), e.seq));
        push_number(line, buf, a.t_s);
        line.push(',');
        push_number(line, buf, a.v_mps);
        line.push(',');
        push_number(line, buf, a.road.z_r_hat_m);
        let latency_us = e.t_ns.saturating_sub(e.source_t_ns) as f64 / 1e3;
        line.push_str(&format!(",{},{latency_us:.1}\n", u8::from(a.road.valid)));
        out.write_all(line.as_bytes())
    }

    fn row_preview(&mut self, corner: Corner, p: &RearPreview) -> std::io::Result<()> {
        let Sink::Plain(out, buf, line) = self else {
            return Ok(());
        };
        let standing = p.flags & preview_flags::STANDING != 0;
        for k in 0..PREVIEW_POINTS {
            let Some(z) = p.at(k) else { continue };
            line.clear();
            push_motion(
                line,
                buf,
                corner,
                p.seq,
                p.t_s,
                p.t_ns,
                p.v_mps,
                p.distance_m,
            );
            push_number(line, buf, p.start_m + k as f64 * p.dx_m);
            line.push(',');
            push_number(line, buf, z);
            line.push(',');
            if !standing {
                push_number(line, buf, f64::from(p.eta_s[k]));
            }
            line.push_str(&format!(",{}\n", u8::from(standing)));
            out.write_all(line.as_bytes())?;
        }
        Ok(())
    }

    fn row_vehicle(&mut self, corner: Corner, v: &VehicleState) -> std::io::Result<()> {
        let Sink::Plain(out, buf, line) = self else {
            return Ok(());
        };
        line.clear();
        push_motion(
            line,
            buf,
            corner,
            v.seq,
            v.t_s,
            v.t_ns,
            v.v_mps,
            v.distance_m,
        );
        if let Some(c) = v.class() {
            line.push(c.letter());
        }
        line.push(',');
        if v.flags & vehicle_flags::CLASS != 0 {
            push_number(line, buf, v.gd_n0_m3);
        }
        let confirmed = v.flags & vehicle_flags::REAR_CONFIRMED != 0;
        line.push_str(&format!(",{},{},", v.corners, u8::from(confirmed)));
        if v.flags & vehicle_flags::POSITION != 0 {
            push_number(line, buf, v.lat_deg);
            line.push(',');
            push_number(line, buf, v.lon_deg);
        } else {
            line.push(',');
        }
        line.push('\n');
        out.write_all(line.as_bytes())
    }

    fn row_segment(&mut self, corner: Corner, r: &SegmentRecord) -> std::io::Result<()> {
        let Sink::Plain(out, buf, line) = self else {
            return Ok(());
        };
        line.clear();
        let (segment, place) = wire::road_segment(r);
        push_segment(line, buf, corner.name(), &segment, place.mid);
        out.write_all(line.as_bytes())
    }

    fn row_state(&mut self, corner: Corner, s: &RoadState) -> std::io::Result<()> {
        match self {
            Sink::States(w) => w.write_corner(corner, &wire::estimate(s)),
            Sink::Plain(..) => Ok(()),
        }
    }
}

/// The leading columns of a preview or vehicle row, each followed by a comma:
/// `corner,seq,t_s,t_ns,v_mps,distance_m,`.
#[allow(clippy::too_many_arguments)]
fn push_motion(
    line: &mut String,
    buf: &mut Numbers,
    corner: Corner,
    seq: u64,
    t_s: f64,
    t_ns: u64,
    v_mps: f64,
    distance_m: f64,
) {
    line.push_str(&format!("{},{},", corner.name(), seq));
    push_number(line, buf, t_s);
    line.push_str(&format!(",{t_ns},"));
    push_number(line, buf, v_mps);
    line.push(',');
    push_number(line, buf, distance_m);
    line.push(',');
}

struct Tap<'a> {
    args: &'a TapArgs,
    corner: Option<Corner>,
    corners: usize,
    /// The first corner whose end of drive `--until-end` waits for (the preview has rear
    /// corners only).
    corners_from: usize,
    rows: u64,
    ended: [bool; roadprof_proto::MAX_CORNERS],
    tracker: SeqTracker,
    /// (corner, source publish time, latency), ns (with `--latency`).
    latencies: Vec<(usize, u64, u64)>,
    /// Per corner, the source publish time of its end-of-drive marker: the outputs stamped
    /// with it were held back by the look-ahead and released all at once by the marker.
    end_sources: [Option<u64>; roadprof_proto::MAX_CORNERS],
}

impl Tap<'_> {
    /// Counts one message; true when the tap is done.
    fn take<T: Message>(
        &mut self,
        m: &T,
        end: bool,
        sink: &mut Sink,
        write: fn(&mut Sink, Corner, &T) -> std::io::Result<()>,
    ) -> Result<bool> {
        let Ok(corner) = Corner::try_from(m.corner_byte()) else {
            return Ok(false);
        };
        if self.corner.is_some_and(|c| c != corner) {
            return Ok(false);
        }
        self.tracker.observe(corner.index(), m.seq());
        if end {
            self.ended[corner.index()] = true;
            self.end_sources[corner.index()] = m.source_t_ns();
        } else {
            write(sink, corner, m)?;
            self.rows += 1;
            if self.args.latency
                && let Some(source) = m.source_t_ns()
            {
                self.latencies
                    .push((corner.index(), source, m.t_ns().saturating_sub(source)));
            }
        }
        let all_ended = match self.corner {
            Some(c) => self.ended[c.index()],
            None => self.ended[self.corners_from.min(self.corners)..self.corners]
                .iter()
                .all(|e| *e),
        };
        Ok(self.args.count.is_some_and(|n| self.rows >= n) || (self.args.until_end && all_ended))
    }
}

fn pump<T: Message>(
    ipc: &Ipc,
    sub: &DataSubscriber<T>,
    tap: &mut Tap,
    sink: &mut Sink,
    is_end: fn(&T) -> bool,
    write: fn(&mut Sink, Corner, &T) -> std::io::Result<()>,
) -> Result<()> {
    let timeout = (tap.args.timeout > 0.0).then(|| Duration::from_secs_f64(tap.args.timeout));
    let mut last = Instant::now();
    let mut failure: Option<anyhow::Error> = None;
    loop {
        let mut done = false;
        let n = sub
            .drain(|m| {
                if done || failure.is_some() {
                    return;
                }
                match tap.take(m, is_end(m), sink, write) {
                    Ok(d) => done = d,
                    Err(e) => failure = Some(e),
                }
            })
            .map_err(|e| anyhow!("{e}"))?;
        if let Some(e) = failure {
            return Err(e);
        }
        if done {
            return Ok(());
        }
        if n > 0 {
            last = Instant::now();
        } else if let Some(t) = timeout
            && last.elapsed() >= t
        {
            bail!("no message for {:.1} s", t.as_secs_f64());
        }
        if ipc.stop_requested() {
            return Ok(());
        }
        // An interrupted wait (e.g. SIGCONT after SIGSTOP) is not an error: drain again.
        if sub.wait(Duration::from_millis(200)).is_err() && !ipc.sleep(Duration::from_millis(10)) {
            return Ok(());
        }
    }
}

/// Taps `name` into a plain CSV with `header`: subscribes, writes the header, pumps; returns the
/// name, the sink (to flush) and how the pumping ended.
fn plain<T: Message>(
    ipc: &Ipc,
    name: String,
    header: &str,
    mut out: BufWriter<Box<dyn Write>>,
    tap: &mut Tap,
    is_end: fn(&T) -> bool,
    write: fn(&mut Sink, Corner, &T) -> std::io::Result<()>,
) -> Result<(String, Sink, Result<()>)> {
    let sub = ipc.subscriber::<T>(&name)?;
    eprintln!("tap: subscribed to {name}");
    writeln!(out, "{header}")?;
    let mut sink = Sink::Plain(out, Numbers::new(), String::with_capacity(256));
    let r = pump(ipc, &sub, tap, &mut sink, is_end, write);
    Ok((name, sink, r))
}

/// Runs `roadprof tap`.
pub fn cmd_tap(args: &TapArgs) -> Result<()> {
    let config = args.common.load()?;
    let vid = &config.pipeline.vehicle_id;
    let corner = match &args.corner {
        Some(c) => Some(
            Corner::from_name(c)
                .ok_or_else(|| anyhow!("--corner {c}: expected FL, FR, RL or RR"))?,
        ),
        None => None,
    };
    let node = format!("tap-{}", std::process::id());
    let ipc = Ipc::new(&config.iceoryx2, vid, &node)?;
    let dest: Box<dyn Write> = match &args.out {
        Some(p) => {
            Box::new(File::create(p).with_context(|| format!("cannot create {}", p.display()))?)
        }
        None => Box::new(std::io::stdout().lock()),
    };
    let out = BufWriter::with_capacity(1 << 16, dest);
    let mut tap = Tap {
        args,
        corner,
        corners: config.pipeline.corners,
        corners_from: 0,
        rows: 0,
        ended: [false; roadprof_proto::MAX_CORNERS],
        tracker: SeqTracker::default(),
        latencies: Vec::new(),
        end_sources: [None; roadprof_proto::MAX_CORNERS],
    };
    let (name, mut sink, result) = match args.stream {
        Stream::Samples => plain(
            &ipc,
            names::samples(vid),
            "t_s,v_mps,z_s,z_us,z_def,zdd_s,zdd_us,f_damper,z_r_true,class_true,corner,seq,invalid,t_ns",
            out,
            &mut tap,
            CornerSample::is_end_of_drive,
            Sink::row_sample,
        )?,
        Stream::Estimates => plain(
            &ipc,
            names::estimates(vid),
            "corner,seq,t_s,v_mps,z_r_hat_m,valid,latency_us",
            out,
            &mut tap,
            RoadEstimate::is_end_of_drive,
            Sink::row_estimate,
        )?,
        Stream::Preview => {
            // The rear corners only.
            tap.corners_from = 2;
            plain(
                &ipc,
                names::preview(vid),
                "corner,seq,t_s,t_ns,v_mps,distance_m,x_m,z_r_m,eta_s,standing",
                out,
                &mut tap,
                RearPreview::is_end_of_drive,
                Sink::row_preview,
            )?
        }
        Stream::Vehicle => {
            // One stream, on the front axle.
            tap.corners = 1;
            plain(
                &ipc,
                names::vehicle(vid),
                "corner,seq,t_s,t_ns,v_mps,distance_m,class,gd_n0_m3,corners,rear_confirmed,lat_deg,lon_deg",
                out,
                &mut tap,
                VehicleState::is_end_of_drive,
                Sink::row_vehicle,
            )?
        }
        Stream::Segments => plain(
            &ipc,
            names::segments(vid),
            SEGMENT_HEADER,
            out,
            &mut tap,
            SegmentRecord::is_end_of_drive,
            Sink::row_segment,
        )?,
        Stream::States => {
            let name = names::states(vid);
            let sub = ipc.subscriber::<RoadState>(&name)?;
            eprintln!("tap: subscribed to {name}");
            let mut sink = Sink::States(Box::new(EstimateWriter::with_corner_column(out)?));
            let r = pump(
                &ipc,
                &sub,
                &mut tap,
                &mut sink,
                RoadState::is_end_of_drive,
                Sink::row_state,
            );
            (name, sink, r)
        }
    };
    match &mut sink {
        Sink::States(w) => w.flush()?,
        Sink::Plain(w, ..) => w.flush()?,
    }
    let lost: u64 = tap.tracker.lost.iter().sum();
    eprintln!("tap: {} rows from {name}; {lost} lost (seq gaps)", tap.rows);
    if args.latency && !tap.latencies.is_empty() {
        let summary = |mut l: Vec<u64>| -> String {
            l.sort_unstable();
            let q = |p: f64| l[((l.len() - 1) as f64 * p).round() as usize] as f64 / 1e3;
            format!(
                "p50 {:.1} us, p99 {:.1} us, p99.9 {:.1} us, max {:.1} us over {} messages",
                q(0.5),
                q(0.99),
                q(0.999),
                q(1.0),
                l.len()
            )
        };
        let all: Vec<u64> = tap.latencies.iter().map(|l| l.2).collect();
        eprintln!(
            "tap: latency from the acquisition's publish: {}",
            summary(all)
        );
        // A finite drive ends with a burst: the look-ahead's worth of outputs of every corner,
        // released by the end marker and stamped with its publish time. A drive that goes on
        // has no such burst, so the live figures leave it out.
        let (flushed, live): (Vec<&(usize, u64, u64)>, Vec<_>) = tap
            .latencies
            .iter()
            .partition(|(c, source, _)| tap.end_sources[*c] == Some(*source));
        if !flushed.is_empty() && !live.is_empty() {
            eprintln!(
                "tap: latency without the end-of-drive flush ({} messages released by the end markers): {}",
                flushed.len(),
                summary(live.iter().map(|l| l.2).collect())
            );
        }
    }
    result
}
