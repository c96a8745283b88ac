//! Drive CSV in, estimate CSV out (the contracts of docs/architecture.md).
//!
//! The reader streams: one [`DriveSample`] per row, with every problem reported as file:line
//! (and column) plus what was expected. A non-finite or empty sensor value is not an error: it
//! makes that sample a missing observation, counted in [`ReadStats`]; the estimators carry on.

use std::fs::File;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

use roadprof_estimator::IsoClass;
use roadprof_estimator::drive::{Drive, DriveSample, Measurement};
use roadprof_estimator::iso8608::class_letter;
use roadprof_estimator::pipeline::{Estimate, RoadEvent};
use thiserror::Error;

/// Columns every drive CSV must have.
pub const REQUIRED_COLUMNS: [&str; 8] = [
    "t_s", "v_mps", "z_s", "z_us", "z_def", "zdd_s", "zdd_us", "f_damper",
];
/// The header of the estimate CSV written by replay.
pub const ESTIMATE_HEADER: &str = "t_s,z_r_hat_m,freq_hz,amplitude_m,gd_n0_m3,class,v_mps,psd_m2_per_hz,valid,waviness,event,m_s_kg";

/// What can be wrong with a drive CSV. Every variant names the file and, where it applies, the
/// line (1-based, header = line 1) and column.
#[derive(Debug, Error)]
pub enum CsvError {
    /// The file cannot be opened or read.
    #[error("{path}: cannot read: {source}")]
    Io {
        /// File.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// No header line.
    #[error("{path}: empty file; expected a header line with columns {expected}")]
    Empty {
        /// File.
        path: PathBuf,
        /// Required columns.
        expected: String,
    },
    /// A header without data rows.
    #[error("{path}: no data rows after the header")]
    NoRows {
        /// File.
        path: PathBuf,
    },
    /// A required column is absent from the header.
    #[error("{path}:1: missing column '{column}'; header has: {found}")]
    MissingColumn {
        /// File.
        path: PathBuf,
        /// The absent column.
        column: &'static str,
        /// The header as found.
        found: String,
    },
    /// A column appears twice.
    #[error("{path}:1: column '{column}' appears more than once")]
    DuplicateColumn {
        /// File.
        path: PathBuf,
        /// The repeated column.
        column: String,
    },
    /// A row with a different number of fields than the header.
    #[error("{path}:{line}: {found} fields, expected {expected} (as in the header)")]
    FieldCount {
        /// File.
        path: PathBuf,
        /// Line.
        line: u64,
        /// Header's field count.
        expected: usize,
        /// This row's field count.
        found: usize,
    },
    /// A value that is not a number.
    #[error("{path}:{line}: column '{column}': '{value}' is not a number")]
    NotNumeric {
        /// File.
        path: PathBuf,
        /// Line.
        line: u64,
        /// Column name.
        column: &'static str,
        /// The text found.
        value: String,
    },
    /// A class that is not A–H or '-'.
    #[error("{path}:{line}: column 'class_true': '{value}' is not a class (expected A-H or -)")]
    BadClass {
        /// File.
        path: PathBuf,
        /// Line.
        line: u64,
        /// The text found.
        value: String,
    },
    /// Time does not increase strictly, or is not finite.
    #[error(
        "{path}:{line}: column 't_s': {t} does not increase (previous row {prev}); expected strictly increasing finite time"
    )]
    TimeNotIncreasing {
        /// File.
        path: PathBuf,
        /// Line.
        line: u64,
        /// This row's time.
        t: f64,
        /// Previous row's time.
        prev: f64,
    },
}

/// Counters of what the reader met.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ReadStats {
    /// Data rows read.
    pub rows: u64,
    /// Rows with at least one non-finite or empty sensor value (missing observations).
    pub missing_rows: u64,
}

/// Indices of the known columns in the file's header.
#[derive(Debug, Clone, Copy)]
struct Layout {
    required: [usize; 8],
    z_r_true: Option<usize>,
    class_true: Option<usize>,
    fields: usize,
}

/// Streams [`DriveSample`]s out of a drive CSV.
pub struct DriveReader<R: BufRead> {
    path: PathBuf,
    input: R,
    layout: Layout,
    line_no: u64,
    line: String,
    prev_t: f64,
    stats: ReadStats,
    /// Field boundaries of the current line, reused between rows.
    fields: Vec<(usize, usize)>,
}

impl DriveReader<BufReader<File>> {
    /// Opens `path` and reads its header.
    pub fn open(path: &Path) -> Result<Self, CsvError> {
        let file = File::open(path).map_err(|source| CsvError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        DriveReader::new(path, BufReader::with_capacity(1 << 16, file))
    }
}

impl<R: BufRead> DriveReader<R> {
    /// Reads the header from `input`; `path` is used in messages.
    pub fn new(path: &Path, mut input: R) -> Result<Self, CsvError> {
        let path = path.to_path_buf();
        let mut header = String::new();
        let n = input
            .read_line(&mut header)
            .map_err(|source| CsvError::Io {
                path: path.clone(),
                source,
            })?;
        let header = header.trim_start_matches('\u{feff}').trim_end();
        if n == 0 || header.is_empty() {
            return Err(CsvError::Empty {
                path,
                expected: REQUIRED_COLUMNS.join(","),
            });
        }
        let names: Vec<&str> = header.split(',').map(str::trim).collect();
        for (i, name) in names.iter().enumerate() {
            if names[..i].contains(name) {
                return Err(CsvError::DuplicateColumn {
                    path,
                    column: (*name).to_string(),
                });
            }
        }
        let find = |c: &str| names.iter().position(|n| *n == c);
        let mut required = [0usize; 8];
        for (slot, column) in required.iter_mut().zip(REQUIRED_COLUMNS) {
            *slot = find(column).ok_or_else(|| CsvError::MissingColumn {
                path: path.clone(),
                column,
                found: header.to_string(),
            })?;
        }
        let layout = Layout {
            required,
            z_r_true: find("z_r_true"),
            class_true: find("class_true"),
            fields: names.len(),
        };
        Ok(DriveReader {
            path,
            input,
            layout,
            line_no: 1,
            line: String::with_capacity(256),
            prev_t: f64::NEG_INFINITY,
            stats: ReadStats::default(),
            fields: Vec::with_capacity(layout.fields + 1),
        })
    }

    /// Counters so far.
    pub fn stats(&self) -> ReadStats {
        self.stats
    }

    /// The next sample, `Ok(None)` at the end of the file.
    pub fn next_sample(&mut self) -> Result<Option<DriveSample>, CsvError> {
        loop {
            self.line.clear();
            let n = self
                .input
                .read_line(&mut self.line)
                .map_err(|source| CsvError::Io {
                    path: self.path.clone(),
                    source,
                })?;
            if n == 0 {
                return Ok(None);
            }
            self.line_no += 1;
            if !self.line.trim().is_empty() {
                break;
            }
        }
        let line = self.line.trim_end_matches(['\n', '\r']);
        self.fields.clear();
        let mut start = 0;
        for (i, b) in line.bytes().enumerate() {
            if b == b',' {
                self.fields.push((start, i));
                start = i + 1;
            }
        }
        self.fields.push((start, line.len()));
        if self.fields.len() != self.layout.fields {
            return Err(CsvError::FieldCount {
                path: self.path.clone(),
                line: self.line_no,
                expected: self.layout.fields,
                found: self.fields.len(),
            });
        }
        let field = |i: usize| {
            let (a, b) = self.fields[i];
            line[a..b].trim()
        };
        let mut values = [0.0f64; 8];
        let mut missing = false;
        for (k, (value, &col)) in values.iter_mut().zip(&self.layout.required).enumerate() {
            *value = self.number(field(col), REQUIRED_COLUMNS[k])?;
            missing |= !value.is_finite();
        }
        let t = values[0];
        if !(t.is_finite() && t > self.prev_t) {
            return Err(CsvError::TimeNotIncreasing {
                path: self.path.clone(),
                line: self.line_no,
                t,
                prev: self.prev_t,
            });
        }
        self.prev_t = t;
        let z_r_true_m = match self.layout.z_r_true {
            Some(col) => {
                let v = self.number(field(col), "z_r_true")?;
                v.is_finite().then_some(v)
            }
            None => None,
        };
        let class_true = match self.layout.class_true {
            Some(col) => {
                let text = field(col);
                if text == "-" || text.is_empty() {
                    None
                } else {
                    Some(
                        IsoClass::from_letter(text).ok_or_else(|| CsvError::BadClass {
                            path: self.path.clone(),
                            line: self.line_no,
                            value: text.to_string(),
                        })?,
                    )
                }
            }
            None => None,
        };
        self.stats.rows += 1;
        if missing {
            self.stats.missing_rows += 1;
        }
        Ok(Some(DriveSample {
            m: Measurement {
                t_s: t,
                v_mps: values[1],
                z_s_m: values[2],
                z_us_m: values[3],
                z_def_m: values[4],
                zdd_s_mps2: values[5],
                zdd_us_mps2: values[6],
                f_damper_n: values[7],
            },
            z_r_true_m,
            class_true,
        }))
    }

    /// Parses one numeric field: empty → missing (NaN); `nan`/`inf` accepted as missing values.
    fn number(&self, text: &str, column: &'static str) -> Result<f64, CsvError> {
        if text.is_empty() {
            return Ok(f64::NAN);
        }
        text.parse::<f64>().map_err(|_| CsvError::NotNumeric {
            path: self.path.clone(),
            line: self.line_no,
            column,
            value: text.chars().take(40).collect(),
        })
    }
}

/// Reads a whole drive CSV into memory, with the reader's counters.
pub fn read_drive(path: &Path) -> Result<(Drive, ReadStats), CsvError> {
    let mut reader = DriveReader::open(path)?;
    let mut samples = Vec::new();
    while let Some(s) = reader.next_sample()? {
        samples.push(s);
    }
    if samples.is_empty() {
        return Err(CsvError::NoRows {
            path: path.to_path_buf(),
        });
    }
    let sample_rate_hz = Drive::rate_from_time(&samples).unwrap_or(200.0);
    Ok((
        Drive {
            samples,
            sample_rate_hz,
        },
        reader.stats(),
    ))
}

/// Writes a drive (with truth columns) as a drive CSV. Numbers use the shortest representation
/// that reads back to the same bits, so same input ⇒ same bytes.
pub fn write_drive<W: Write>(out: &mut W, drive: &Drive) -> std::io::Result<()> {
    writeln!(
        out,
        "t_s,v_mps,z_s,z_us,z_def,zdd_s,zdd_us,f_damper,z_r_true,class_true"
    )?;
    let mut buf = ryu::Buffer::new();
    let mut line = String::with_capacity(256);
    for s in &drive.samples {
        line.clear();
        let m = &s.m;
        for (i, v) in [
            m.t_s,
            m.v_mps,
            m.z_s_m,
            m.z_us_m,
            m.z_def_m,
            m.zdd_s_mps2,
            m.zdd_us_mps2,
            m.f_damper_n,
            s.z_r_true_m.unwrap_or(f64::NAN),
        ]
        .into_iter()
        .enumerate()
        {
            if i > 0 {
                line.push(',');
            }
            push_number(&mut line, &mut buf, v);
        }
        line.push(',');
        line.push(class_letter(s.class_true));
        line.push('\n');
        out.write_all(line.as_bytes())?;
    }
    Ok(())
}

/// Appends `v` in shortest round-trip form (`nan`/`inf` spelled out).
fn push_number(line: &mut String, buf: &mut ryu::Buffer, v: f64) {
    if v.is_finite() {
        line.push_str(buf.format_finite(v));
    } else if v.is_nan() {
        line.push_str("nan");
    } else if v > 0.0 {
        line.push_str("inf");
    } else {
        line.push_str("-inf");
    }
}

/// The `event` column of a row with an event: `KIND:HEIGHT_M:LENGTH_M:DISTANCE_M`, e.g.
/// `pothole:-0.034:0.55:176.3` (kind `pothole`, `bump` or `joint`; height relative to the road
/// around it, negative for a hole; length along the road; distance travelled at its start, all
/// in m). Empty on rows without an event.
fn push_event(line: &mut String, buf: &mut ryu::Buffer, ev: &RoadEvent) {
    line.push_str(ev.kind.name());
    for v in [ev.height_m, ev.length_m, ev.distance_m] {
        line.push(':');
        push_number(line, buf, v);
    }
}

/// Writes estimate-CSV rows; holds its buffers so rows cost no allocation.
pub struct EstimateWriter<W: Write> {
    out: W,
    buf: ryu::Buffer,
    line: String,
}

impl<W: Write> EstimateWriter<W> {
    /// Writes the header.
    pub fn new(mut out: W) -> std::io::Result<Self> {
        writeln!(out, "{ESTIMATE_HEADER}")?;
        Ok(EstimateWriter {
            out,
            buf: ryu::Buffer::new(),
            line: String::with_capacity(256),
        })
    }

    /// Writes one row.
    pub fn write(&mut self, e: &Estimate) -> std::io::Result<()> {
        self.line.clear();
        let r = &e.roughness;
        for (i, v) in [
            e.t_s,
            e.road.z_r_hat_m,
            r.freq_hz,
            r.amplitude_m,
            r.gd_n0_m3,
        ]
        .into_iter()
        .enumerate()
        {
            if i > 0 {
                self.line.push(',');
            }
            push_number(&mut self.line, &mut self.buf, v);
        }
        self.line.push(',');
        self.line.push(class_letter(r.class));
        self.line.push(',');
        push_number(&mut self.line, &mut self.buf, e.v_mps);
        self.line.push(',');
        push_number(&mut self.line, &mut self.buf, r.psd_m2_per_hz);
        self.line.push(',');
        self.line.push(if e.road.valid { '1' } else { '0' });
        self.line.push(',');
        push_number(&mut self.line, &mut self.buf, r.waviness);
        self.line.push(',');
        if let Some(ev) = &r.event {
            push_event(&mut self.line, &mut self.buf, ev);
        }
        // The observer model's sprung mass (0 = the observer has none), kept last.
        self.line.push(',');
        push_number(&mut self.line, &mut self.buf, e.m_s_kg);
        self.line.push('\n');
        self.out.write_all(self.line.as_bytes())
    }

    /// Flushes the inner writer.
    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }

    /// Flushes and returns the inner writer.
    pub fn finish(mut self) -> std::io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use roadprof_estimator::pipeline::FeatureKind;
    use roadprof_estimator::pipeline::{RoadOutput, Roughness};

    #[test]
    fn estimate_rows_end_with_waviness_event_and_mass() {
        let row = |waviness: f64, event: Option<RoadEvent>| {
            let mut w = EstimateWriter::new(Vec::new()).unwrap();
            w.write(&Estimate {
                t_s: 1.5,
                v_mps: 10.0,
                road: RoadOutput {
                    z_r_hat_m: 0.001,
                    valid: true,
                },
                roughness: Roughness {
                    gd_n0_m3: 6.4e-5,
                    class: Some(IsoClass::B),
                    waviness,
                    event,
                    ..Roughness::default()
                },
                m_s_kg: 412.5,
                adaptation_resets: 0,
            })
            .unwrap();
            String::from_utf8(w.finish().unwrap()).unwrap()
        };
        let plain = row(2.13, None);
        let mut lines = plain.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        assert_eq!(header[header.len() - 3..], ["waviness", "event", "m_s_kg"]);
        let fields: Vec<&str> = lines.next().unwrap().split(',').collect();
        assert_eq!(fields.len(), header.len());
        assert_eq!(fields[header.len() - 3], "2.13");
        assert_eq!(fields[header.len() - 2], "");
        assert_eq!(fields[header.len() - 1], "412.5");
        let with = row(
            0.0,
            Some(RoadEvent {
                kind: FeatureKind::Pothole,
                height_m: -0.034,
                length_m: 0.55,
                distance_m: 176.25,
            }),
        );
        let event = with.lines().nth(1).unwrap().rsplit(',').nth(1).unwrap();
        assert_eq!(event, "pothole:-0.034:0.55:176.25");
        assert!(with.lines().nth(1).unwrap().contains(",0.0,pothole"));
    }

    fn parse(text: &str) -> Result<Vec<DriveSample>, CsvError> {
        let mut r = DriveReader::new(Path::new("drive.csv"), text.as_bytes())?;
        let mut v = Vec::new();
        while let Some(s) = r.next_sample()? {
            v.push(s);
        }
        Ok(v)
    }

    const HEADER: &str = "t_s,v_mps,z_s,z_us,z_def,zdd_s,zdd_us,f_damper,z_r_true,class_true\n";

    #[test]
    fn estimate_rows_end_with_the_sprung_mass() {
        let mut w = EstimateWriter::new(Vec::new()).unwrap();
        let e = Estimate {
            t_s: 1.5,
            v_mps: 10.0,
            m_s_kg: 412.5,
            ..Estimate::default()
        };
        w.write(&e).unwrap();
        let text = String::from_utf8(w.finish().unwrap()).unwrap();
        let mut lines = text.lines();
        assert!(
            lines
                .next()
                .unwrap()
                .ends_with(",valid,waviness,event,m_s_kg")
        );
        let row = lines.next().unwrap();
        assert_eq!(row.split(',').count(), ESTIMATE_HEADER.split(',').count());
        assert!(row.ends_with(",0,0.0,,412.5"), "{row}");
    }

    #[test]
    fn reads_columns_in_any_order_and_ignores_extras() {
        let text = "extra,class_true,f_damper,zdd_us,zdd_s,z_def,z_us,z_s,v_mps,t_s\n\
                    x,B,8,7,6,5,4,3,2,0.0\n\
                    y,-,8,7,6,5,4,3,2,0.005\n";
        let rows = parse(text).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0].m.f_damper_n, 8.0);
        assert_eq!(rows[0].m.z_s_m, 3.0);
        assert_eq!(rows[0].class_true, Some(IsoClass::B));
        assert_eq!(rows[1].class_true, None);
        assert_eq!(rows[0].z_r_true_m, None);
    }

    #[test]
    fn every_malformation_names_file_line_and_column() {
        let cases: [(&str, &str); 6] = [
            ("", "drive.csv: empty file"),
            (
                "t_s,v_mps,z_s,z_us,z_def,zdd_s,zdd_us\n0,1,2,3,4,5,6\n",
                "drive.csv:1: missing column 'f_damper'",
            ),
            (
                &format!("{HEADER}0,1,2,3,4,5,6,7,8\n"),
                "drive.csv:2: 9 fields, expected 10",
            ),
            (
                &format!("{HEADER}0,1,2,3,4,abc,6,7,8,A\n"),
                "drive.csv:2: column 'zdd_s': 'abc' is not a number",
            ),
            (
                &format!("{HEADER}0,1,2,3,4,5,6,7,8,A\n0,1,2,3,4,5,6,7,8,A\n"),
                "drive.csv:3: column 't_s': 0 does not increase",
            ),
            (
                &format!("{HEADER}0,1,2,3,4,5,6,7,8,Q\n"),
                "drive.csv:2: column 'class_true': 'Q' is not a class",
            ),
        ];
        for (text, expected) in cases {
            let err = parse(text).unwrap_err().to_string();
            assert!(
                err.starts_with(expected),
                "{err:?} should start with {expected:?}"
            );
        }
    }

    #[test]
    fn non_finite_values_are_missing_observations_not_errors() {
        let text = format!(
            "{HEADER}0,1,nan,3,4,5,6,7,8,A\n0.005,1,2,inf,,5,6,7,8,A\n0.01,1,2,3,4,5,6,7,8,A\n"
        );
        let mut r = DriveReader::new(Path::new("d.csv"), text.as_bytes()).unwrap();
        let mut n = 0;
        while r.next_sample().unwrap().is_some() {
            n += 1;
        }
        assert_eq!(n, 3);
        assert_eq!(
            r.stats(),
            ReadStats {
                rows: 3,
                missing_rows: 2
            }
        );
    }

    #[test]
    fn drive_round_trips_bit_exactly() {
        let samples: Vec<DriveSample> = (0..5)
            .map(|i| DriveSample {
                m: Measurement {
                    t_s: i as f64 * 0.005,
                    v_mps: 8.333333333333334,
                    z_s_m: 1.0 / 3.0 * 1e-3,
                    z_us_m: -2e-5,
                    z_def_m: 1e-300,
                    zdd_s_mps2: 0.1,
                    zdd_us_mps2: -12.5,
                    f_damper_n: 3.0,
                },
                z_r_true_m: Some(0.002),
                class_true: Some(IsoClass::D),
            })
            .collect();
        let drive = Drive {
            samples,
            sample_rate_hz: 200.0,
        };
        let mut bytes = Vec::new();
        write_drive(&mut bytes, &drive).unwrap();
        let back = parse(std::str::from_utf8(&bytes).unwrap()).unwrap();
        assert_eq!(back, drive.samples);
    }
}
