//! `roadprof iri PROFILE.csv [--segment 100] [--out FILE]`: the International Roughness Index of
//! a longitudinal profile (Golden Car at 80 km/h, World Bank TP 46), per segment and overall.
//!
//! Input: a CSV with a header holding `x_m,z_m` (other columns ignored), distance and elevation
//! in metres, x strictly increasing and equally spaced (every x within 1 % of a sample interval
//! of the straight grid from the first to the last row), every value finite. Output:
//! `start_m,end_m,iri_m_per_km`, one row per segment, to `--out` or standard output; the
//! whole-profile IRI goes to standard error. A last partial segment is written with its real end
//! when it covers at least half a segment; a shorter tail is not written as a row (stderr says
//! so) but is part of the whole-profile IRI. Segments are reporting windows: the car runs on
//! across their boundaries ([`roadprof_estimator::iri`]).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use clap::Args;
use roadprof_estimator::iri::{IriMeter, IriSegment, LEAD_IN_M, MAX_DX_M, MIN_DX_M};

use crate::csv_io::{CsvError, CsvRows, Numbers, push_number};

/// Largest departure of a row's x from the equally spaced grid, in sample intervals.
pub const SPACING_TOLERANCE: f64 = 0.01;

/// Arguments of `roadprof iri`.
#[derive(Args)]
pub struct IriArgs {
    /// Profile CSV with columns `x_m,z_m` (metres, equally spaced).
    profile: PathBuf,
    /// Reporting segment length, m.
    #[arg(long, default_value_t = 100.0)]
    segment: f64,
    /// Output CSV (`start_m,end_m,iri_m_per_km`); standard output when absent or `-`.
    #[arg(long)]
    out: Option<PathBuf>,
}

/// One row of the profile and the line it came from.
#[derive(Debug, Clone, Copy)]
struct Row {
    x_m: f64,
    z_m: f64,
    line: u64,
}

/// A finite number from field `i`, or an error naming file:line:column and the text.
fn finite(rows: &CsvRows<impl std::io::BufRead>, i: usize, column: &'static str) -> Result<f64> {
    let v = rows.number(i, column)?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(CsvError::BadValue {
            path: rows.path().to_path_buf(),
            line: rows.line_no(),
            column,
            value: format!("'{}'", rows.field(i)),
            expected: "expected a finite number".into(),
        }
        .into())
    }
}

/// Reads and checks a profile: header, numbers, increasing and equally spaced x, the lead-in.
/// Returns the rows and the sample interval.
fn read_profile(path: &Path) -> Result<(Vec<Row>, f64)> {
    let mut rows = CsvRows::open(path, &["x_m", "z_m"])?;
    let (ix, iz) = (rows.required_column("x_m")?, rows.required_column("z_m")?);
    let mut profile: Vec<Row> = Vec::new();
    while rows.next_row()? {
        let row = Row {
            x_m: finite(&rows, ix, "x_m")?,
            z_m: finite(&rows, iz, "z_m")?,
            line: rows.line_no(),
        };
        if let Some(prev) = profile.last()
            && row.x_m <= prev.x_m
        {
            bail!(
                "{}:{}: column 'x_m': {} does not increase (line {}: {}); expected strictly increasing distance",
                path.display(),
                row.line,
                row.x_m,
                prev.line,
                prev.x_m
            );
        }
        profile.push(row);
    }
    let (Some(first), Some(last)) = (profile.first(), profile.last()) else {
        return Err(CsvError::NoRows {
            path: path.to_path_buf(),
        }
        .into());
    };
    let length = last.x_m - first.x_m;
    if length < LEAD_IN_M {
        bail!(
            "{}:{}: the profile ends {length} m after its start (x_m {} at line {}); the IRI needs at least the {LEAD_IN_M} m lead-in",
            path.display(),
            last.line,
            first.x_m,
            first.line
        );
    }
    let dx = length / (profile.len() - 1) as f64;
    if !(MIN_DX_M..=MAX_DX_M).contains(&dx) {
        bail!(
            "{}: sample interval {dx} m ({} rows over {length} m) is out of range: expected {MIN_DX_M} m to {MAX_DX_M} m",
            path.display(),
            profile.len()
        );
    }
    for (i, r) in profile.iter().enumerate() {
        let grid = first.x_m + i as f64 * dx;
        if (r.x_m - grid).abs() > SPACING_TOLERANCE * dx {
            bail!(
                "{}:{}: column 'x_m': {} is off the equally spaced grid (expected {grid} for a {dx} m interval, tolerance {} % of it); the profile must be equally spaced",
                path.display(),
                r.line,
                r.x_m,
                100.0 * SPACING_TOLERANCE
            );
        }
    }
    Ok((profile, dx))
}

/// Writes one `start_m,end_m,iri_m_per_km` row.
fn write_segment(out: &mut impl Write, buf: &mut Numbers, s: &IriSegment) -> Result<()> {
    let mut line = String::with_capacity(64);
    for (i, v) in [s.start_m, s.end_m, s.iri_m_per_km].into_iter().enumerate() {
        if i > 0 {
            line.push(',');
        }
        push_number(&mut line, buf, v);
    }
    writeln!(out, "{line}")?;
    Ok(())
}

/// `roadprof iri`.
pub fn cmd_iri(a: &IriArgs) -> Result<()> {
    if !(a.segment.is_finite() && a.segment > 0.0) {
        bail!(
            "--segment {}: expected a positive length in metres",
            a.segment
        );
    }
    let (profile, dx) = read_profile(&a.profile)?;
    if a.segment < dx {
        bail!(
            "--segment {}: shorter than the profile's sample interval {dx} m",
            a.segment
        );
    }
    let mut meter = IriMeter::new(dx, profile[0].x_m, a.segment)
        .map_err(|e| anyhow!("{}: {e}", a.profile.display()))?;
    let sink: Box<dyn Write> = match &a.out {
        Some(p) if p.as_os_str() != "-" => {
            Box::new(File::create(p).with_context(|| format!("cannot create {}", p.display()))?)
        }
        _ => Box::new(std::io::stdout().lock()),
    };
    let mut out = BufWriter::new(sink);
    writeln!(out, "start_m,end_m,iri_m_per_km")?;
    let mut buf = Numbers::new();
    let mut written = 0usize;
    let mut io: Result<()> = Ok(());
    for r in &profile {
        meter
            .push(r.z_m, &mut |s| {
                if io.is_ok() {
                    io = write_segment(&mut out, &mut buf, &s);
                    written += 1;
                }
            })
            .map_err(|e| anyhow!("{}:{}: {e}", a.profile.display(), r.line))?;
    }
    io.context("cannot write the IRI table")?;
    let summary = meter
        .finish()
        .map_err(|e| anyhow!("{}: {e}", a.profile.display()))?;
    if let Some(s) = &summary.last_segment {
        write_segment(&mut out, &mut buf, s).context("cannot write the IRI table")?;
        written += 1;
    }
    out.flush().context("cannot write the IRI table")?;
    eprintln!(
        "IRI {:.3} m/km over {} m of {} ({} rows, dx {dx} m, base {} m); {written} segment(s) of {} m",
        summary.iri_m_per_km,
        summary.length_m,
        a.profile.display(),
        profile.len(),
        meter.base_m(),
        a.segment
    );
    if summary.unreported_tail_m > 0.0 {
        eprintln!(
            "note: the last {} m (shorter than half a segment) has no row of its own; it is in the overall IRI",
            summary.unreported_tail_m
        );
    }
    Ok(())
}
