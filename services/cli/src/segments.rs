//! `roadprof segments DRIVE.csv --vehicle V [--length 100] --out FILE`: one row per corner and
//! road segment (class, Gd(n0), waviness, IRI of the estimated road, events, position of its
//! midpoint), from the default estimator (or `--observer`/`--classifier`) run per corner.
//!
//! Output columns: [`SEGMENT_HEADER`]. `corner` is `-` for a one-corner recording without a
//! `corner` column; empty fields are unknown values (no class decided, no IRI in the 11 m
//! lead-in or over too much invalid road, no position fix in the drive). The position fixes
//! are the front axle's: a rear corner's segment midpoint is looked up a wheelbase behind it
//! (as the live vehicle service does).

use std::io::Write;

use anyhow::{Result, anyhow};
use roadprof_estimator::classify::{Odometer, RoadSegment, Segmenter, Track};
use roadprof_estimator::drive::Drive;
use roadprof_estimator::iso8608::class_letter;
use roadprof_estimator::methods::{self, ClassifierMethod, MethodSettings, ObserverMethod};
use roadprof_estimator::vehicle::VehicleConfig;
use roadprof_proto::Corner;

use crate::csv_io::{CornerDrives, Numbers, push_number};

/// Header of the segments CSV.
pub const SEGMENT_HEADER: &str = "corner,start_m,end_m,t_start_s,t_end_s,class,gd_n0_m3,waviness,iri_m_per_km,events,lat_deg,lon_deg";

/// The methods a segments run uses.
pub struct Methods<'a> {
    /// Observer.
    pub observer: ObserverMethod,
    /// Classifier.
    pub classifier: ClassifierMethod,
    /// Their settings.
    pub settings: &'a MethodSettings,
}

/// Writes the segments of every corner of `drives` to `out` (corner by corner); returns how
/// many rows were written. `vehicle_for` gives the car designed for a drive's sample rate.
pub fn write_segments(
    drives: &CornerDrives,
    vehicle_for: &dyn Fn(&Drive) -> VehicleConfig,
    m: &Methods,
    length_m: f64,
    out: &mut dyn Write,
) -> Result<usize> {
    writeln!(out, "{SEGMENT_HEADER}")?;
    let mut buf = Numbers::new();
    let mut line = String::with_capacity(160);
    let mut rows = 0;
    for ((corner, drive), fixes) in drives.drives.iter().zip(&drives.fixes) {
        let vehicle = vehicle_for(drive);
        let mut pipeline = methods::build_pipeline(m.observer, m.classifier, &vehicle, m.settings)
            .map_err(|e| anyhow!("{e}"))?;
        let track = track_of(drive, fixes);
        let mut segmenter = Segmenter::new(length_m).map_err(|e| anyhow!("--length: {e}"))?;
        let mut segments: Vec<RoadSegment> = Vec::new();
        for s in &drive.samples {
            if let Some(e) = pipeline.push(&s.m) {
                segmenter.push(&e, &mut |seg| segments.push(seg));
            }
        }
        pipeline.finish(&mut |e| segmenter.push(&e, &mut |seg| segments.push(seg)));
        segmenter.finish(&mut |seg| segments.push(seg));
        let name = corner.map_or("-", Corner::name);
        let behind = if corner.is_some_and(Corner::is_rear) {
            vehicle.wheelbase_m
        } else {
            0.0
        };
        for seg in &segments {
            line.clear();
            let midpoint = track.at(0.5 * (seg.start_m + seg.end_m) - behind);
            push_segment(&mut line, &mut buf, name, seg, midpoint);
            out.write_all(line.as_bytes())?;
            rows += 1;
        }
    }
    out.flush()?;
    Ok(rows)
}

/// The drive's fixes placed on its odometer.
fn track_of(drive: &Drive, fixes: &[(usize, f64, f64)]) -> Track {
    let mut odometer = Odometer::default();
    let mut next = fixes.iter().peekable();
    let mut placed = Vec::with_capacity(fixes.len());
    for (i, s) in drive.samples.iter().enumerate() {
        let x = odometer.advance(s.m.t_s, s.m.v_mps);
        while let Some((_, lat, lon)) = next.next_if(|f| f.0 == i) {
            placed.push((x, *lat, *lon));
        }
    }
    Track::new(placed)
}

/// One CSV row (with its newline); `midpoint` is the segment's position when known.
pub fn push_segment(
    line: &mut String,
    buf: &mut Numbers,
    corner: &str,
    s: &RoadSegment,
    midpoint: Option<(f64, f64)>,
) {
    let mut num = |line: &mut String, v: f64| {
        line.push(',');
        if v.is_finite() {
            push_number(line, buf, v);
        }
    };
    line.push_str(corner);
    for v in [s.start_m, s.end_m, s.t_start_s, s.t_end_s] {
        num(line, v);
    }
    line.push(',');
    if s.class.is_some() {
        line.push(class_letter(s.class));
    }
    for v in [s.gd_n0_m3, s.waviness, s.iri_m_per_km] {
        num(line, v);
    }
    line.push_str(&format!(",{}", s.events));
    let (lat, lon) = midpoint.unwrap_or((f64::NAN, f64::NAN));
    num(line, lat);
    num(line, lon);
    line.push('\n');
}
