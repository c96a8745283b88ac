//! Drive CSV in, estimate CSV out (the contracts of docs/architecture.md).
//!
//! The reader streams: one [`DriveSample`] per row, with every problem reported as file:line
//! (and column) plus what was expected. A non-finite or empty sensor value is not an error: it
//! makes that sample a missing observation, counted in [`ReadStats`]; the estimators carry on.
//!
//! A drive of several corners has a `corner` column (`FL`, `FR`, `RL`, `RR`); the rows of the
//! corners share `t_s` and may come grouped by time or by corner (time increases within each
//! corner). A file without that column is one corner's recording.

use std::fs::File;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

use roadprof_estimator::IsoClass;
use roadprof_estimator::drive::{Drive, DriveSample, Measurement};
use roadprof_estimator::iso8608::class_letter;
use roadprof_estimator::pipeline::{Estimate, RoadEvent};
use roadprof_proto::{Corner, MAX_CORNERS};
use thiserror::Error;

/// Columns every drive CSV must have.
pub const REQUIRED_COLUMNS: [&str; 8] = [
    "t_s", "v_mps", "z_s", "z_us", "z_def", "zdd_s", "zdd_us", "f_damper",
];
/// The header of the estimate CSV written by replay.
pub const ESTIMATE_HEADER: &str = "t_s,z_r_hat_m,freq_hz,amplitude_m,gd_n0_m3,class,v_mps,psd_m2_per_hz,valid,waviness,event,m_s_kg,m_us_kg,k_t_n_per_m,body_accel_bias_mps2";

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
    /// A problem with the `corner` column.
    #[error(transparent)]
    Corner(#[from] CornerError),
    /// A value that is a number but not an acceptable one (non-finite, out of order, ...).
    #[error("{path}:{line}: column '{column}': {value}: {expected}")]
    BadValue {
        /// File.
        path: PathBuf,
        /// Line.
        line: u64,
        /// Column name.
        column: &'static str,
        /// The value found, as text.
        value: String,
        /// What was expected instead, in words.
        expected: String,
    },
    /// Time does not increase strictly, or is not finite.
    #[error(
        "{path}:{line}: column 't_s': {t} does not increase (previous row{of_corner} {prev}); expected strictly increasing finite time"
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
        /// ` of corner XX` in a multi-corner file, else empty.
        of_corner: String,
    },
}

/// What can be wrong with the `corner` column of a multi-corner drive CSV.
#[derive(Debug, Error)]
pub enum CornerError {
    /// A corner name that is not FL, FR, RL or RR.
    #[error(
        "{path}:{line}: column 'corner': '{value}' is not a corner (expected FL, FR, RL or RR)"
    )]
    Unknown {
        /// File.
        path: PathBuf,
        /// Line.
        line: u64,
        /// The text found.
        value: String,
    },
    /// A second row of the same corner at the same time.
    #[error("{path}:{line}: corner {corner} at t_s = {t} again (first at line {first_line})")]
    Duplicate {
        /// File.
        path: PathBuf,
        /// Line.
        line: u64,
        /// The corner.
        corner: &'static str,
        /// The time.
        t: f64,
        /// Line of the first row with this corner and time.
        first_line: u64,
    },
    /// A command that takes one corner was given a drive of several.
    #[error(
        "{path}: a drive of {corners} ('corner' column); this command takes one corner's recording (select one with --corner)"
    )]
    SeveralCorners {
        /// File.
        path: PathBuf,
        /// The corners found, e.g. `FL, FR`.
        corners: String,
    },
    /// The corner asked for is not in the file.
    #[error("{path}: no rows of corner {corner}; the file has {corners}")]
    Absent {
        /// File.
        path: PathBuf,
        /// The corner asked for.
        corner: &'static str,
        /// The corners found.
        corners: String,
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

/// A CSV file read row by row against its header: the header's checks (empty file, duplicate
/// and missing columns) and each row's (field count, numbers), every problem named as
/// file:line and column. Blank lines are skipped. Shared by the drive reader and other tables.
pub struct CsvRows<R: BufRead> {
    path: PathBuf,
    input: R,
    names: Vec<String>,
    line_no: u64,
    line: String,
    /// Field boundaries of the current line, reused between rows.
    spans: Vec<(usize, usize)>,
}

impl CsvRows<BufReader<File>> {
    /// Opens `path` and reads its header, which must hold every column of `required`.
    pub fn open(path: &Path, required: &[&'static str]) -> Result<Self, CsvError> {
        let file = File::open(path).map_err(|source| CsvError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        CsvRows::new(path, BufReader::with_capacity(1 << 16, file), required)
    }
}

impl<R: BufRead> CsvRows<R> {
    /// Reads the header from `input` (`path` is used in messages); it must hold every column of
    /// `required`.
    pub fn new(path: &Path, mut input: R, required: &[&'static str]) -> Result<Self, CsvError> {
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
                expected: required.join(","),
            });
        }
        let names: Vec<String> = header.split(',').map(|n| n.trim().to_string()).collect();
        for (i, name) in names.iter().enumerate() {
            if names[..i].contains(name) {
                return Err(CsvError::DuplicateColumn {
                    path,
                    column: name.clone(),
                });
            }
        }
        if let Some(column) = required.iter().find(|c| !names.iter().any(|n| n == *c)) {
            return Err(CsvError::MissingColumn {
                path,
                column,
                found: header.to_string(),
            });
        }
        let fields = names.len();
        Ok(CsvRows {
            path,
            input,
            names,
            line_no: 1,
            line: String::with_capacity(256),
            spans: Vec::with_capacity(fields + 1),
        })
    }

    /// Index of column `name` in the header.
    pub fn column(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }

    /// Index of a column the header was checked to hold (`required` of [`CsvRows::new`]).
    pub fn required_column(&self, name: &'static str) -> Result<usize, CsvError> {
        self.column(name).ok_or_else(|| CsvError::MissingColumn {
            path: self.path.clone(),
            column: name,
            found: self.names.join(","),
        })
    }

    /// The file, for messages.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Line number of the current row (1-based, header = line 1).
    pub fn line_no(&self) -> u64 {
        self.line_no
    }

    /// Advances to the next non-blank row; `Ok(false)` at the end of the file. Checks its
    /// field count against the header.
    pub fn next_row(&mut self) -> Result<bool, CsvError> {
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
                return Ok(false);
            }
            self.line_no += 1;
            if !self.line.trim().is_empty() {
                break;
            }
        }
        let line = self.line.trim_end_matches(['\n', '\r']);
        split_fields(line.as_bytes(), &mut self.spans);
        if self.spans.len() != self.names.len() {
            return Err(CsvError::FieldCount {
                path: self.path.clone(),
                line: self.line_no,
                expected: self.names.len(),
                found: self.spans.len(),
            });
        }
        Ok(true)
    }

    /// Field `i` of the current row, trimmed.
    pub fn field(&self, i: usize) -> &str {
        let (a, b) = self.spans[i];
        self.line[a..b].trim()
    }

    /// Field `i` of the current row as a number: empty → missing (NaN); `nan`/`inf` accepted
    /// (as missing values for the caller to judge); anything else names file:line:column.
    pub fn number(&self, i: usize, column: &'static str) -> Result<f64, CsvError> {
        let (a, b) = self.spans[i];
        // Nearly every field is a bare number: parsed as it stands, trimmed only if that fails.
        if let Some(v) = crate::decimal::parse_f64(&self.line.as_bytes()[a..b]) {
            return Ok(v);
        }
        let text = self.field(i);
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

/// The (start, end) byte spans of the comma-separated fields of `line` into `spans`.
///
/// Eight bytes at a time: XOR with `,,,,,,,,` zeroes the commas, and an exact zero-byte test
/// (no carries between bytes) marks them; a word holds one or two commas at most, so the loop
/// over its marks is short. About twice as fast as a byte loop (whose branch on every byte is
/// mispredicted at each comma), and the replay reads every row through it.
fn split_fields(line: &[u8], spans: &mut Vec<(usize, usize)>) {
    const COMMAS: u64 = u64::from_le_bytes([b','; 8]);
    const LOW7: u64 = 0x7f7f_7f7f_7f7f_7f7f;
    spans.clear();
    let mut start = 0;
    let mut chunks = line.chunks_exact(8);
    let mut base = 0;
    for chunk in &mut chunks {
        let mut word = [0u8; 8];
        word.copy_from_slice(chunk);
        let w = u64::from_le_bytes(word) ^ COMMAS;
        let mut marks = !(((w & LOW7).wrapping_add(LOW7)) | w | LOW7);
        while marks != 0 {
            let i = base + (marks.trailing_zeros() / 8) as usize;
            spans.push((start, i));
            start = i + 1;
            marks &= marks - 1;
        }
        base += 8;
    }
    for (k, &b) in chunks.remainder().iter().enumerate() {
        if b == b',' {
            spans.push((start, base + k));
            start = base + k + 1;
        }
    }
    spans.push((start, line.len()));
}

/// Streams [`DriveSample`]s out of a drive CSV.
pub struct DriveReader<R: BufRead> {
    rows: CsvRows<R>,
    required: [usize; 8],
    z_r_true: Option<usize>,
    class_true: Option<usize>,
    corner: Option<usize>,
    /// `lat_deg` and `lon_deg` columns (both or neither).
    position: Option<(usize, usize)>,
    /// The current row's position fix, when it has one.
    fix: Option<(f64, f64)>,
    /// Time and line of the previous row, per corner (index 0 without a `corner` column).
    prev: [(f64, u64); MAX_CORNERS],
    stats: ReadStats,
}

impl DriveReader<BufReader<File>> {
    /// Opens `path` and reads its header.
    pub fn open(path: &Path) -> Result<Self, CsvError> {
        DriveReader::from_rows(CsvRows::open(path, &REQUIRED_COLUMNS)?)
    }
}

impl<R: BufRead> DriveReader<R> {
    /// Reads the header from `input`; `path` is used in messages.
    pub fn new(path: &Path, input: R) -> Result<Self, CsvError> {
        DriveReader::from_rows(CsvRows::new(path, input, &REQUIRED_COLUMNS)?)
    }

    fn from_rows(rows: CsvRows<R>) -> Result<Self, CsvError> {
        let mut required = [0usize; 8];
        for (slot, column) in required.iter_mut().zip(REQUIRED_COLUMNS) {
            *slot = rows.required_column(column)?;
        }
        let position = match (rows.column("lat_deg"), rows.column("lon_deg")) {
            (Some(lat), Some(lon)) => Some((lat, lon)),
            (None, None) => None,
            // A position needs both: the missing one is named, with the header.
            // (`required_column` fails here, naming the absent one.)
            (Some(_), None) => rows.required_column("lon_deg").map(|_| None)?,
            (None, Some(_)) => rows.required_column("lat_deg").map(|_| None)?,
        };
        Ok(DriveReader {
            z_r_true: rows.column("z_r_true"),
            class_true: rows.column("class_true"),
            corner: rows.column("corner"),
            position,
            fix: None,
            rows,
            required,
            prev: [(f64::NEG_INFINITY, 0); MAX_CORNERS],
            stats: ReadStats::default(),
        })
    }

    /// Counters so far.
    pub fn stats(&self) -> ReadStats {
        self.stats
    }

    /// The position fix of the row last read (`lat_deg`, `lon_deg`), when it has one: GNSS
    /// fixes come at their own rate, so most rows have none.
    pub fn position(&self) -> Option<(f64, f64)> {
        self.fix
    }

    /// True when the file has position columns.
    pub fn has_positions(&self) -> bool {
        self.position.is_some()
    }

    /// True when the file has a `corner` column (a drive of one or several corners).
    pub fn has_corner_column(&self) -> bool {
        self.corner.is_some()
    }

    /// Leaves the truth columns (`z_r_true`, `class_true`) unread, for a reader of the sensor
    /// columns only (a replay): its rows carry no truth, and the truth's text is not checked.
    pub fn without_truth(mut self) -> Self {
        self.z_r_true = None;
        self.class_true = None;
        self
    }

    /// The next sample of a one-corner recording, `Ok(None)` at the end of the file. A file
    /// with a `corner` column is read with [`DriveReader::next_row`] instead; here it is an
    /// error once a second corner appears.
    pub fn next_sample(&mut self) -> Result<Option<DriveSample>, CsvError> {
        let first = self.prev.iter().position(|p| p.1 > 0);
        match self.next_row()? {
            None => Ok(None),
            Some((Some(corner), sample)) => match first {
                Some(i) if i != corner.index() => Err(CornerError::SeveralCorners {
                    path: self.rows.path().to_path_buf(),
                    corners: format!("{} and {}", Corner::ALL[i].name(), corner.name()),
                }
                .into()),
                _ => Ok(Some(sample)),
            },
            Some((None, sample)) => Ok(Some(sample)),
        }
    }

    /// The next row: its corner (`None` without a `corner` column) and sample; `Ok(None)` at
    /// the end of the file.
    pub fn next_row(&mut self) -> Result<Option<(Option<Corner>, DriveSample)>, CsvError> {
        if !self.rows.next_row()? {
            return Ok(None);
        }
        let rows = &self.rows;
        let mut values = [0.0f64; 8];
        let mut missing = false;
        for (k, (value, &col)) in values.iter_mut().zip(&self.required).enumerate() {
            *value = rows.number(col, REQUIRED_COLUMNS[k])?;
            missing |= !value.is_finite();
        }
        let corner = match self.corner {
            Some(col) => {
                let text = rows.field(col);
                Some(Corner::from_name(text).ok_or_else(|| CornerError::Unknown {
                    path: rows.path().to_path_buf(),
                    line: rows.line_no(),
                    value: text.chars().take(40).collect(),
                })?)
            }
            None => None,
        };
        let t = values[0];
        let (prev_t, prev_line) = self.prev[corner.map_or(0, Corner::index)];
        if t == prev_t
            && let Some(corner) = corner
        {
            return Err(CornerError::Duplicate {
                path: rows.path().to_path_buf(),
                line: rows.line_no(),
                corner: corner.name(),
                t,
                first_line: prev_line,
            }
            .into());
        }
        if !(t.is_finite() && t > prev_t) {
            return Err(CsvError::TimeNotIncreasing {
                path: rows.path().to_path_buf(),
                line: rows.line_no(),
                t,
                prev: prev_t,
                of_corner: corner.map_or(String::new(), |c| format!(" of corner {}", c.name())),
            });
        }
        self.prev[corner.map_or(0, Corner::index)] = (t, rows.line_no());
        self.fix = match self.position {
            Some((lat, lon)) => position_fix(rows, lat, lon)?,
            None => None,
        };
        let z_r_true_m = match self.z_r_true {
            Some(col) => {
                let v = rows.number(col, "z_r_true")?;
                v.is_finite().then_some(v)
            }
            None => None,
        };
        let class_true = match self.class_true {
            Some(col) => {
                let text = rows.field(col);
                if text == "-" || text.is_empty() {
                    None
                } else {
                    Some(
                        IsoClass::from_letter(text).ok_or_else(|| CsvError::BadClass {
                            path: rows.path().to_path_buf(),
                            line: rows.line_no(),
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
        Ok(Some((
            corner,
            DriveSample {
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
            },
        )))
    }
}

/// One row of a drive: its corner (`None` without a `corner` column) and sample.
pub type DriveRow = (Option<Corner>, DriveSample);

/// Rows a [`ReadAhead`] hands over at once.
const READ_AHEAD_BATCH: usize = 4096;

/// Batches a [`ReadAhead`] may hold before its consumer takes them: about 100 k rows (≈ 10 MB),
/// more than the reader parses while a replay designs its estimators (≈ 45 ms when this was
/// chosen, 10–20 ms since), so that the reading does not stall then.
const READ_AHEAD_BATCHES: usize = 24;

/// A [`DriveReader`] on a thread of its own, reading ahead in batches of rows: parsing the CSV
/// (about a third of a replay's time) runs beside the estimators on a second core. Rows and the
/// first error come in file order, exactly as [`DriveReader::next_row`] gives them.
///
/// Position fixes are not carried over: for readers of the samples only.
pub struct ReadAhead<R: BufRead + Send + 'static> {
    rx: Option<std::sync::mpsc::Receiver<Result<Vec<DriveRow>, CsvError>>>,
    batch: std::vec::IntoIter<DriveRow>,
    thread: Option<std::thread::JoinHandle<DriveReader<R>>>,
}

impl<R: BufRead + Send + 'static> ReadAhead<R> {
    /// Starts reading the rest of `reader` on a new thread.
    pub fn spawn(mut reader: DriveReader<R>) -> Self {
        let (tx, rx) = std::sync::mpsc::sync_channel(READ_AHEAD_BATCHES);
        let thread = std::thread::spawn(move || {
            loop {
                let mut batch = Vec::with_capacity(READ_AHEAD_BATCH);
                let mut failed = None;
                while batch.len() < READ_AHEAD_BATCH {
                    match reader.next_row() {
                        Ok(Some(row)) => batch.push(row),
                        Ok(None) => break,
                        Err(e) => {
                            failed = Some(e);
                            break;
                        }
                    }
                }
                let more = batch.len() == READ_AHEAD_BATCH;
                // A send fails only when the consumer has gone: nothing left to do.
                if !batch.is_empty() && tx.send(Ok(batch)).is_err() {
                    return reader;
                }
                if let Some(e) = failed {
                    let _ = tx.send(Err(e));
                    return reader;
                }
                if !more {
                    return reader;
                }
            }
        });
        ReadAhead {
            rx: Some(rx),
            batch: Vec::new().into_iter(),
            thread: Some(thread),
        }
    }

    /// The next row; `Ok(None)` at the end of the file.
    pub fn next_row(&mut self) -> Result<Option<DriveRow>, CsvError> {
        loop {
            if let Some(row) = self.batch.next() {
                return Ok(Some(row));
            }
            let Some(rx) = &self.rx else {
                return Ok(None);
            };
            match rx.recv() {
                Ok(Ok(batch)) => self.batch = batch.into_iter(),
                Ok(Err(e)) => {
                    self.rx = None;
                    return Err(e);
                }
                // The reader has finished and every batch was taken.
                Err(_) => {
                    self.rx = None;
                    return Ok(None);
                }
            }
        }
    }

    /// Stops reading (if it has not finished) and gives the reader back, for its counters.
    /// `None` if the reading thread panicked.
    pub fn finish(mut self) -> Option<DriveReader<R>> {
        self.stop()
    }

    fn stop(&mut self) -> Option<DriveReader<R>> {
        // Dropping the receiver makes a blocked send fail, so the thread ends.
        self.rx = None;
        self.thread.take()?.join().ok()
    }
}

impl<R: BufRead + Send + 'static> Drop for ReadAhead<R> {
    fn drop(&mut self) {
        let _ = self.stop();
    }
}

/// The `lat_deg`/`lon_deg` fields of the current row: both empty = no fix; both in range = a
/// fix; anything else names file:line:column.
fn position_fix<R: BufRead>(
    rows: &CsvRows<R>,
    lat_col: usize,
    lon_col: usize,
) -> Result<Option<(f64, f64)>, CsvError> {
    let (lat_text, lon_text) = (rows.field(lat_col), rows.field(lon_col));
    if lat_text.is_empty() && lon_text.is_empty() {
        return Ok(None);
    }
    let bad = |column: &'static str, value: &str, expected: &str| CsvError::BadValue {
        path: rows.path().to_path_buf(),
        line: rows.line_no(),
        column,
        value: if value.is_empty() {
            "empty".into()
        } else {
            value.chars().take(40).collect()
        },
        expected: expected.into(),
    };
    if lat_text.is_empty() || lon_text.is_empty() {
        let (column, other) = if lat_text.is_empty() {
            ("lat_deg", "lon_deg")
        } else {
            ("lon_deg", "lat_deg")
        };
        return Err(bad(
            column,
            "",
            &format!("expected a value where {other} has one (a fix has both, or neither)"),
        ));
    }
    let lat = rows.number(lat_col, "lat_deg")?;
    let lon = rows.number(lon_col, "lon_deg")?;
    if !(lat.is_finite() && (-90.0..=90.0).contains(&lat)) {
        return Err(bad(
            "lat_deg",
            lat_text,
            "expected a latitude in -90..90 degrees",
        ));
    }
    if !(lon.is_finite() && (-180.0..=180.0).contains(&lon)) {
        return Err(bad(
            "lon_deg",
            lon_text,
            "expected a longitude in -180..180 degrees",
        ));
    }
    Ok(Some((lat, lon)))
}

/// Reads a whole one-corner drive CSV into memory, with the reader's counters (a file with a
/// `corner` column must hold a single corner; see [`read_drive_corners`] for several).
pub fn read_drive(path: &Path) -> Result<(Drive, ReadStats), CsvError> {
    let mut drives = read_drive_corners(path)?;
    let stats = drives.stats;
    Ok((drives.take(path, None)?, stats))
}

/// One position fix of a drive: (index of its sample in the drive, lat_deg, lon_deg).
pub type PositionRow = (usize, f64, f64);

/// A drive of one or several corners: each corner's rows as its own [`Drive`], in corner order
/// (FL, FR, RL, RR). A file without a `corner` column gives one entry with corner `None`.
#[derive(Debug, Clone)]
pub struct CornerDrives {
    /// The corners' drives.
    pub drives: Vec<(Option<Corner>, Drive)>,
    /// Per drive (same order), its position fixes.
    pub fixes: Vec<Vec<PositionRow>>,
    /// The reader's counters over all rows.
    pub stats: ReadStats,
}

impl CornerDrives {
    /// The corners found, e.g. `FL, FR, RL, RR` (`-` for a file without a `corner` column).
    pub fn names(&self) -> String {
        let names: Vec<&str> = self
            .drives
            .iter()
            .map(|(c, _)| c.map_or("-", Corner::name))
            .collect();
        names.join(", ")
    }

    /// A line per corner that ends well before the others (more than one sample period): its
    /// rows are all used, but it has no data after its end. Empty when all end together.
    pub fn early_ends(&self) -> Vec<String> {
        let end = |d: &Drive| d.samples.last().map_or(f64::NEG_INFINITY, |s| s.m.t_s);
        let last = self
            .drives
            .iter()
            .map(|(_, d)| end(d))
            .fold(f64::NEG_INFINITY, f64::max);
        self.drives
            .iter()
            .filter(|(_, d)| ends_early(end(d), last, d.sample_rate_hz))
            .map(|(c, d)| {
                format!(
                    "corner {} ends at t_s = {} s after {} rows, {:.3} s before the last corner",
                    c.map_or("-", Corner::name),
                    end(d),
                    d.samples.len(),
                    last - end(d)
                )
            })
            .collect()
    }

    /// Removes and returns the drive of `corner`, or of the only corner when `corner` is `None`.
    pub fn take(&mut self, path: &Path, corner: Option<Corner>) -> Result<Drive, CornerError> {
        self.take_with_fixes(path, corner).map(|(drive, _)| drive)
    }

    /// [`CornerDrives::take`], with the drive's position fixes (sample index, lat, lon).
    pub fn take_with_fixes(
        &mut self,
        path: &Path,
        corner: Option<Corner>,
    ) -> Result<(Drive, Vec<PositionRow>), CornerError> {
        let i = self.index_of(path, corner)?;
        let fixes = self.fixes.swap_remove(i);
        Ok((self.drives.swap_remove(i).1, fixes))
    }

    /// Keeps only the drive (and fixes) of `corner`.
    pub fn keep(&mut self, path: &Path, corner: Corner) -> Result<(), CornerError> {
        let i = self.index_of(path, Some(corner))?;
        self.drives.swap(0, i);
        self.fixes.swap(0, i);
        self.drives.truncate(1);
        self.fixes.truncate(1);
        Ok(())
    }

    /// Index of the drive of `corner`, or of the only corner when `corner` is `None`.
    fn index_of(&self, path: &Path, corner: Option<Corner>) -> Result<usize, CornerError> {
        let index = match corner {
            None if self.drives.len() == 1 => Some(0),
            None => {
                return Err(CornerError::SeveralCorners {
                    path: path.to_path_buf(),
                    corners: self.names(),
                });
            }
            Some(c) => self.drives.iter().position(|(k, _)| *k == Some(c)),
        };
        index.ok_or_else(|| CornerError::Absent {
            path: path.to_path_buf(),
            corner: corner.map_or("-", Corner::name),
            corners: self.names(),
        })
    }
}

/// True when a corner whose rows end at `end_t_s` ends early against the last corner's end
/// `last_t_s`: more than 1.5 sample periods before it.
pub fn ends_early(end_t_s: f64, last_t_s: f64, rate_hz: f64) -> bool {
    end_t_s < last_t_s - 1.5 / rate_hz
}

/// Rows read to find a drive's sample rate (median time step): in replay, evaluate and the
/// services alike.
pub const RATE_PROBE_ROWS: usize = 64;

/// Rows of a drive CSV with their corner (`None` without a `corner` column).
pub type HeadRows = Vec<(Option<Corner>, DriveSample)>;

/// The next `RATE_PROBE_ROWS` rows of `reader` (every corner's), for the rate probe.
pub fn head_rows<R: BufRead>(reader: &mut DriveReader<R>) -> Result<HeadRows, CsvError> {
    let mut head = Vec::with_capacity(RATE_PROBE_ROWS);
    while head.len() < RATE_PROBE_ROWS {
        match reader.next_row()? {
            Some(row) => head.push(row),
            None => break,
        }
    }
    Ok(head)
}

/// The samples of the first corner among `head` (a drive of several corners interleaves them).
pub fn first_corner_samples(head: &HeadRows) -> Vec<DriveSample> {
    let first_corner = head.first().and_then(|(c, _)| *c);
    head.iter()
        .filter(|(c, _)| *c == first_corner)
        .map(|(_, s)| *s)
        .collect()
}

/// The sample rate of the drive CSV at `path` from its first rows (`None` when too few).
pub fn csv_sample_rate(path: &Path) -> Result<Option<f64>, CsvError> {
    let mut reader = DriveReader::open(path)?;
    let head = head_rows(&mut reader)?;
    Ok(Drive::rate_from_time(&first_corner_samples(&head)))
}

/// The pipeline's sample rate for a drive sampled at `file_hz`: the drive's when none is set
/// (`configured` 0), else `configured` if it is the drive's to 1 %; else why not.
pub fn rate_for_drive(configured: f64, file_hz: f64) -> Result<f64, String> {
    if configured == 0.0 {
        return Ok(file_hz);
    }
    if (configured - file_hz).abs() <= 0.01 * file_hz {
        return Ok(configured);
    }
    Err(format!(
        "the drive is sampled at {file_hz:.1} Hz but the pipeline is set to {configured} Hz \
         (pipeline.sample_rate_hz / --sample-rate, the vehicle's rate when 0): leave it unset \
         with `roadprof up` to follow the drive, set it to the drive's rate for every service, \
         or resample the drive"
    ))
}

/// How many corners a drive CSV holds: `None` for a file without a `corner` column (one
/// corner's recording), else the number of distinct corners in its rows (the whole file is
/// checked on the way, so a bad row is reported here).
pub fn count_corners(path: &Path) -> Result<Option<usize>, CsvError> {
    let mut reader = DriveReader::open(path)?;
    if !reader.has_corner_column() {
        return Ok(None);
    }
    let mut seen = [false; MAX_CORNERS];
    while let Some((corner, _)) = reader.next_row()? {
        if let Some(c) = corner {
            seen[c.index()] = true;
        }
    }
    Ok(Some(seen.iter().filter(|s| **s).count()))
}

/// Reads a drive CSV of one or several corners into memory (see the module doc).
pub fn read_drive_corners(path: &Path) -> Result<CornerDrives, CsvError> {
    let mut reader = DriveReader::open(path)?;
    let mut per_corner: [Vec<DriveSample>; MAX_CORNERS] = Default::default();
    let mut fixes: [Vec<(usize, f64, f64)>; MAX_CORNERS] = Default::default();
    let mut plain = Vec::new();
    while let Some((corner, s)) = reader.next_row()? {
        let samples = match corner {
            Some(c) => &mut per_corner[c.index()],
            None => &mut plain,
        };
        if let Some((lat, lon)) = reader.position() {
            fixes[corner.map_or(0, Corner::index)].push((samples.len(), lat, lon));
        }
        samples.push(s);
    }
    let drive = |samples: Vec<DriveSample>| Drive {
        sample_rate_hz: Drive::rate_from_time(&samples).unwrap_or(200.0),
        samples,
    };
    let (drives, fixes): (Vec<(Option<Corner>, Drive)>, Vec<_>) = if reader.has_corner_column() {
        Corner::ALL
            .into_iter()
            .zip(per_corner)
            .zip(fixes)
            .filter(|((_, v), _)| !v.is_empty())
            .map(|((c, v), f)| ((Some(c), drive(v)), f))
            .unzip()
    } else if plain.is_empty() {
        (Vec::new(), Vec::new())
    } else {
        let [first, ..] = fixes;
        (vec![(None, drive(plain))], vec![first])
    };
    if drives.is_empty() {
        return Err(CsvError::NoRows {
            path: path.to_path_buf(),
        });
    }
    Ok(CornerDrives {
        drives,
        fixes,
        stats: reader.stats(),
    })
}

/// Writes a drive (with truth columns) as a drive CSV. Numbers use the shortest representation
/// that reads back to the same bits, so same input ⇒ same bytes.
pub fn write_drive<W: Write>(out: &mut W, drive: &Drive) -> std::io::Result<()> {
    write_drive_on(out, drive, None)
}

/// [`write_drive`], with `lat_deg,lon_deg` columns when `route` is given: the fixes of a car
/// driving it (filled on the rows with a fix, empty between them, as a GNSS receiver gives).
pub fn write_drive_on<W: Write>(
    out: &mut W,
    drive: &Drive,
    mut route: Option<&mut roadprof_estimator::sim::RouteDriver>,
) -> std::io::Result<()> {
    let positions = if route.is_some() {
        ",lat_deg,lon_deg"
    } else {
        ""
    };
    writeln!(
        out,
        "t_s,v_mps,z_s,z_us,z_def,zdd_s,zdd_us,f_damper,z_r_true,class_true{positions}"
    )?;
    let mut buf = Numbers::new();
    let mut line = String::with_capacity(256);
    for s in &drive.samples {
        line.clear();
        push_drive_row(&mut line, &mut buf, s);
        if let Some(r) = route.as_deref_mut() {
            line.push(',');
            if let Some((lat, lon)) = r.fix(s.m.t_s, s.m.v_mps) {
                push_number(&mut line, &mut buf, lat);
                line.push(',');
                push_number(&mut line, &mut buf, lon);
            } else {
                line.push(',');
            }
        }
        line.push('\n');
        out.write_all(line.as_bytes())?;
    }
    Ok(())
}

/// Appends the ten drive-CSV columns of `s` (no newline), in [`write_drive`]'s number format.
pub fn push_drive_row(line: &mut String, buf: &mut Numbers, s: &DriveSample) {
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
        push_number(line, buf, v);
    }
    line.push(',');
    line.push(class_letter(s.class_true));
}

/// Shortest round-trip text of finite numbers, with its buffer: the digits and layout of
/// `ryu` (`0.001`, `1e-7`, `1.5e22`; pinned by a test) from `zmij`, which writes them about a
/// third faster (formatting was the estimate writer's largest cost).
#[derive(Default)]
pub struct Numbers {
    digits: zmij::Buffer,
    /// Where a number with a positive exponent is rewritten without the exponent's `+`.
    unsigned: [u8; 32],
}

impl Numbers {
    /// A formatter.
    pub fn new() -> Self {
        Numbers::default()
    }

    /// `v` (finite) in shortest round-trip form.
    pub fn format_finite(&mut self, v: f64) -> &str {
        let Numbers { digits, unsigned } = self;
        let text = digits.format_finite(v);
        let bytes = text.as_bytes();
        // A `+` can only be the exponent's sign, within the last five bytes (`e+308`).
        let tail = bytes.len().saturating_sub(5);
        let Some(plus) = bytes[tail..].iter().position(|&b| b == b'+') else {
            return text;
        };
        // `1.5e+22` → `1.5e22`: everything after the `+` moves one place left.
        let plus = tail + plus;
        let n = bytes.len() - 1;
        unsigned[..plus].copy_from_slice(&bytes[..plus]);
        unsigned[plus..n].copy_from_slice(&bytes[plus + 1..]);
        std::str::from_utf8(&unsigned[..n]).unwrap_or("nan")
    }
}

/// Appends `v` in shortest round-trip form (`nan`/`inf` spelled out).
pub fn push_number(line: &mut String, buf: &mut Numbers, v: f64) {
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
fn push_event(line: &mut String, buf: &mut Numbers, ev: &RoadEvent) {
    line.push_str(ev.kind.name());
    for v in [ev.height_m, ev.length_m, ev.distance_m] {
        line.push(':');
        push_number(line, buf, v);
    }
}

/// Writes estimate-CSV rows; holds its buffers so rows cost no allocation.
pub struct EstimateWriter<W: Write> {
    out: W,
    buf: Numbers,
    line: String,
    with_corner: bool,
    with_preview: bool,
    /// The last text of the columns that often repeat their value from row to row (the
    /// segment's amplitude, level and waviness, the speed, the observer's masses, tyre and body
    /// accelerometer's bias).
    repeats: [LastNumber; REPEATING_COLUMNS],
}

/// Columns of an estimate row kept in [`EstimateWriter`]'s repeat cache.
const REPEATING_COLUMNS: usize = 8;

/// The last finite number a column wrote and its text: a repeated value is copied, not
/// formatted again (formatting was 14 % of a replay's CPU, and on a stable stretch the level,
/// amplitude and waviness repeat on every row).
#[derive(Debug, Clone)]
struct LastNumber {
    bits: u64,
    text: String,
}

impl LastNumber {
    fn new() -> Self {
        LastNumber {
            // A NaN's bits: no finite value matches before the first one is written.
            bits: f64::NAN.to_bits(),
            text: String::with_capacity(32),
        }
    }

    /// Appends `v` to `line` as [`push_number`] does.
    fn push(&mut self, line: &mut String, buf: &mut Numbers, v: f64) {
        if !v.is_finite() {
            push_number(line, buf, v);
            return;
        }
        if v.to_bits() != self.bits {
            self.bits = v.to_bits();
            self.text.clear();
            self.text.push_str(buf.format_finite(v));
        }
        line.push_str(&self.text);
    }
}

impl<W: Write> EstimateWriter<W> {
    /// Writes the header of a one-corner estimate CSV ([`ESTIMATE_HEADER`]).
    pub fn new(out: W) -> std::io::Result<Self> {
        Self::with_header(out, false)
    }

    /// Writes the header of a multi-corner estimate CSV: `corner` first, then
    /// [`ESTIMATE_HEADER`]; rows go through [`EstimateWriter::write_corner`].
    pub fn with_corner_column(out: W) -> std::io::Result<Self> {
        Self::with_header(out, true)
    }

    /// The multi-corner header with two last columns: `preview_z_r_m`, on a rear corner's rows
    /// the road under that wheel as its front wheel estimated it (empty where not known, and on
    /// front rows), and `vehicle_class`, the class fused from the corners at the front axle's
    /// position; rows through [`EstimateWriter::write_corner_preview`].
    pub fn with_corner_and_preview_columns(out: W) -> std::io::Result<Self> {
        let mut w = Self::with_header_of(out, true, true)?;
        w.with_preview = true;
        Ok(w)
    }

    fn with_header(out: W, with_corner: bool) -> std::io::Result<Self> {
        Self::with_header_of(out, with_corner, false)
    }

    fn with_header_of(mut out: W, with_corner: bool, with_preview: bool) -> std::io::Result<Self> {
        let corner = if with_corner { "corner," } else { "" };
        let preview = if with_preview {
            ",preview_z_r_m,vehicle_class"
        } else {
            ""
        };
        writeln!(out, "{corner}{ESTIMATE_HEADER}{preview}")?;
        Ok(EstimateWriter {
            out,
            buf: Numbers::new(),
            line: String::with_capacity(256),
            with_corner,
            with_preview,
            repeats: std::array::from_fn(|_| LastNumber::new()),
        })
    }

    /// Writes one row of a one-corner file.
    pub fn write(&mut self, e: &Estimate) -> std::io::Result<()> {
        self.line.clear();
        self.push_row(e);
        self.out.write_all(self.line.as_bytes())
    }

    /// Writes one row of `corner` (with its corner column when the writer has one).
    pub fn write_corner(&mut self, corner: Corner, e: &Estimate) -> std::io::Result<()> {
        self.write_corner_preview(corner, e, None, None)
    }

    /// Writes one row of `corner` with its preview (`None` = empty) and vehicle class columns
    /// (when the writer has them).
    pub fn write_corner_preview(
        &mut self,
        corner: Corner,
        e: &Estimate,
        preview_m: Option<f64>,
        vehicle_class: Option<IsoClass>,
    ) -> std::io::Result<()> {
        self.line.clear();
        if self.with_corner {
            self.line.push_str(corner.name());
            self.line.push(',');
        }
        self.push_row(e);
        if self.with_preview {
            self.line.pop();
            self.line.push(',');
            if let Some(p) = preview_m.filter(|p| p.is_finite()) {
                push_number(&mut self.line, &mut self.buf, p);
            }
            self.line.push(',');
            self.line.push(class_letter(vehicle_class));
            self.line.push('\n');
        }
        self.out.write_all(self.line.as_bytes())
    }

    fn push_row(&mut self, e: &Estimate) {
        let r = &e.roughness;
        let [
            amplitude,
            level,
            speed,
            waviness,
            mass,
            wheel_mass,
            tyre,
            bias,
        ] = &mut self.repeats;
        let (line, buf) = (&mut self.line, &mut self.buf);
        for v in [e.t_s, e.road.z_r_hat_m, r.freq_hz] {
            push_number(line, buf, v);
            line.push(',');
        }
        amplitude.push(line, buf, r.amplitude_m);
        line.push(',');
        level.push(line, buf, r.gd_n0_m3);
        line.push(',');
        line.push(class_letter(r.class));
        line.push(',');
        speed.push(line, buf, e.v_mps);
        line.push(',');
        push_number(line, buf, r.psd_m2_per_hz);
        line.push(',');
        line.push(if e.road.valid { '1' } else { '0' });
        line.push(',');
        waviness.push(line, buf, r.waviness);
        line.push(',');
        if let Some(ev) = &r.event {
            push_event(line, buf, ev);
        }
        // The observer model's sprung mass, unsprung mass and tyre stiffness (0 = the observer
        // has none) and the body accelerometer's bias it takes off (0 = none), kept last.
        for (column, v) in [
            (mass, e.m_s_kg),
            (wheel_mass, e.m_us_kg),
            (tyre, e.k_t_n_per_m),
            (bias, e.body_accel_bias_mps2),
        ] {
            line.push(',');
            column.push(line, buf, v);
        }
        line.push('\n');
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

/// A row waiting for a [`WriteBehind`]'s thread.
enum PendingRow {
    Plain(Estimate),
    Corner(Corner, Estimate, Option<f64>, Option<IsoClass>),
}

/// Rows a [`WriteBehind`] hands over at once.
const WRITE_BEHIND_BATCH: usize = 2048;

/// An [`EstimateWriter`] on a thread of its own: formatting the numbers (about a fifth of a
/// replay's time) runs beside the estimators. Rows are written in the order they are given;
/// the first write error comes back from the next call (or from [`WriteBehind::finish`]).
pub struct WriteBehind<W: Write + Send + 'static> {
    tx: Option<std::sync::mpsc::SyncSender<Vec<PendingRow>>>,
    batch: Vec<PendingRow>,
    thread: Option<std::thread::JoinHandle<std::io::Result<W>>>,
}

impl<W: Write + Send + 'static> WriteBehind<W> {
    /// Starts `writer` on a new thread.
    pub fn spawn(mut writer: EstimateWriter<W>) -> Self {
        let (tx, rx) = std::sync::mpsc::sync_channel::<Vec<PendingRow>>(4);
        let thread = std::thread::spawn(move || {
            for batch in rx {
                for row in batch {
                    match row {
                        PendingRow::Plain(e) => writer.write(&e)?,
                        PendingRow::Corner(c, e, p, class) => {
                            writer.write_corner_preview(c, &e, p, class)?;
                        }
                    }
                }
            }
            writer.finish()
        });
        WriteBehind {
            tx: Some(tx),
            batch: Vec::with_capacity(WRITE_BEHIND_BATCH),
            thread: Some(thread),
        }
    }

    /// [`EstimateWriter::write`].
    pub fn write(&mut self, e: &Estimate) -> std::io::Result<()> {
        self.push(PendingRow::Plain(*e))
    }

    /// [`EstimateWriter::write_corner_preview`].
    pub fn write_corner_preview(
        &mut self,
        corner: Corner,
        e: &Estimate,
        preview_m: Option<f64>,
        vehicle_class: Option<IsoClass>,
    ) -> std::io::Result<()> {
        self.push(PendingRow::Corner(corner, *e, preview_m, vehicle_class))
    }

    fn push(&mut self, row: PendingRow) -> std::io::Result<()> {
        self.batch.push(row);
        if self.batch.len() >= WRITE_BEHIND_BATCH {
            self.send()?;
        }
        Ok(())
    }

    fn send(&mut self) -> std::io::Result<()> {
        let batch = std::mem::replace(&mut self.batch, Vec::with_capacity(WRITE_BEHIND_BATCH));
        let sent = self.tx.as_ref().is_some_and(|tx| tx.send(batch).is_ok());
        if sent {
            Ok(())
        } else {
            // The thread stopped at a write error: that error.
            Err(self
                .join()
                .err()
                .unwrap_or_else(|| std::io::Error::other("the estimate writer stopped")))
        }
    }

    fn join(&mut self) -> std::io::Result<W> {
        self.tx = None;
        match self.thread.take().map(std::thread::JoinHandle::join) {
            Some(Ok(result)) => result,
            Some(Err(_)) => Err(std::io::Error::other("the estimate writer panicked")),
            None => Err(std::io::Error::other("the estimate writer has finished")),
        }
    }

    /// Writes what is left, flushes and gives the output back.
    pub fn finish(mut self) -> std::io::Result<W> {
        if !self.batch.is_empty() {
            self.send()?;
        }
        self.join()
    }
}

impl<W: Write + Send + 'static> Drop for WriteBehind<W> {
    /// Writes what was given before it is dropped (e.g. the estimates before a bad input row),
    /// as a plain writer's buffer would on drop.
    fn drop(&mut self) {
        if self.thread.is_some() {
            if !self.batch.is_empty() {
                let _ = self.send();
            }
            let _ = self.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use roadprof_estimator::pipeline::FeatureKind;
    use roadprof_estimator::pipeline::{RoadOutput, Roughness};

    #[test]
    fn fields_are_split_at_every_comma_wherever_it_falls_in_a_word() {
        let simple = |line: &str| -> Vec<(usize, usize)> {
            let mut spans = Vec::new();
            let mut start = 0;
            for (i, b) in line.bytes().enumerate() {
                if b == b',' {
                    spans.push((start, i));
                    start = i + 1;
                }
            }
            spans.push((start, line.len()));
            spans
        };
        let mut spans = Vec::new();
        let mut lines: Vec<String> = [
            "",
            ",",
            "a,b,,c",
            "abcdefgh,",
            "abcdefghijklmnop",
            ",,,,,,,,,,,,,,,,,",
            "0.0,14.726946171623243,-0.0009224535509592832,C",
            "ü,€,😀,,x",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        // Every position of a comma in and around a word, and bytes next to ',' in value.
        for len in 0..20 {
            for at in 0..len {
                let mut l: Vec<u8> = (0..len).map(|i| [b'+', b'-', b'.', b'l'][i % 4]).collect();
                l[at] = b',';
                lines.push(String::from_utf8(l).unwrap());
            }
        }
        for line in &lines {
            split_fields(line.as_bytes(), &mut spans);
            assert_eq!(spans, simple(line), "{line:?}");
        }
    }

    #[test]
    fn repeated_values_are_written_as_fresh_ones() {
        // The repeat cache copies a column's last text: every row must read as if each number
        // had been formatted on its own, whether the value repeats, changes or is not finite.
        let mut w = EstimateWriter::new(Vec::new()).unwrap();
        let values = [1.5e-5, 1.5e-5, 2.25e-4, f64::NAN, 2.25e-4, 0.0, -0.0, 1e22];
        for (k, &v) in values.iter().enumerate() {
            let e = Estimate {
                t_s: k as f64,
                v_mps: v,
                m_s_kg: v,
                m_us_kg: v,
                k_t_n_per_m: v,
                body_accel_bias_mps2: v,
                roughness: Roughness {
                    amplitude_m: v,
                    gd_n0_m3: v,
                    waviness: v,
                    ..Roughness::default()
                },
                ..Estimate::default()
            };
            w.write(&e).unwrap();
        }
        let text = String::from_utf8(w.finish().unwrap()).unwrap();
        let mut n = Numbers::new();
        for (line, &v) in text.lines().skip(1).zip(&values) {
            let mut expected = String::new();
            push_number(&mut expected, &mut n, v);
            let f: Vec<&str> = line.split(',').collect();
            for col in [3, 4, 6, 9, 11, 12, 13] {
                assert_eq!(f[col], expected, "column {col} of {line}");
            }
        }
    }

    #[test]
    fn numbers_are_written_as_they_always_were() {
        // The layout of every CSV this project has written (ryu's), positive exponents
        // included, and the exact value back from the text.
        let mut n = Numbers::new();
        for (v, text) in [
            (0.001, "0.001"),
            (1e-7, "1e-7"),
            (1.5e22, "1.5e22"),
            (-0.0, "-0.0"),
            (0.0, "0.0"),
            (123456.0, "123456.0"),
            (5e-324, "5e-324"),
            (f64::MAX, "1.7976931348623157e308"),
            (-f64::MAX, "-1.7976931348623157e308"),
            (1e16, "1e16"),
            (1e15, "1000000000000000.0"),
            (-2.5e-5, "-0.000025"),
            (1.0 / 3.0, "0.3333333333333333"),
        ] {
            assert_eq!(n.format_finite(v), text);
            assert_eq!(text.parse::<f64>().unwrap().to_bits(), v.to_bits());
        }
        let mut line = String::new();
        for v in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 2.0] {
            push_number(&mut line, &mut n, v);
            line.push(',');
        }
        assert_eq!(line, "nan,inf,-inf,2.0,");
    }

    #[test]
    fn estimate_rows_end_with_waviness_event_and_model() {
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
                m_us_kg: 41.25,
                k_t_n_per_m: 205000.0,
                body_accel_bias_mps2: -0.0625,
                ..Estimate::default()
            })
            .unwrap();
            String::from_utf8(w.finish().unwrap()).unwrap()
        };
        let plain = row(2.13, None);
        let mut lines = plain.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        assert_eq!(
            header[header.len() - 6..],
            [
                "waviness",
                "event",
                "m_s_kg",
                "m_us_kg",
                "k_t_n_per_m",
                "body_accel_bias_mps2"
            ]
        );
        let fields: Vec<&str> = lines.next().unwrap().split(',').collect();
        assert_eq!(fields.len(), header.len());
        assert_eq!(fields[header.len() - 6], "2.13");
        assert_eq!(fields[header.len() - 5], "");
        assert_eq!(
            fields[header.len() - 4..],
            ["412.5", "41.25", "205000.0", "-0.0625"]
        );
        let with = row(
            0.0,
            Some(RoadEvent {
                kind: FeatureKind::Pothole,
                height_m: -0.034,
                length_m: 0.55,
                distance_m: 176.25,
            }),
        );
        let event = with.lines().nth(1).unwrap().rsplit(',').nth(4).unwrap();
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
    fn estimate_rows_end_with_the_masses_the_tyre_and_the_bias() {
        let mut w = EstimateWriter::new(Vec::new()).unwrap();
        let e = Estimate {
            t_s: 1.5,
            v_mps: 10.0,
            m_s_kg: 412.5,
            m_us_kg: 41.25,
            k_t_n_per_m: 205000.0,
            body_accel_bias_mps2: 0.0125,
            ..Estimate::default()
        };
        w.write(&e).unwrap();
        let text = String::from_utf8(w.finish().unwrap()).unwrap();
        let mut lines = text.lines();
        assert!(
            lines
                .next()
                .unwrap()
                .ends_with(",valid,waviness,event,m_s_kg,m_us_kg,k_t_n_per_m,body_accel_bias_mps2")
        );
        let row = lines.next().unwrap();
        assert_eq!(row.split(',').count(), ESTIMATE_HEADER.split(',').count());
        assert!(
            row.ends_with(",0,0.0,,412.5,41.25,205000.0,0.0125"),
            "{row}"
        );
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
    fn a_reader_without_truth_leaves_the_truth_columns_unread() {
        let text = format!("{HEADER}0.0,2,3,4,5,6,7,8,0.01,B\n0.005,2,3,4,5,6,7,8,oops,Q\n");
        let path = Path::new("drive.csv");
        // Read with the truth, the second row's truth is refused.
        let mut with = DriveReader::new(path, text.as_bytes()).unwrap();
        assert_eq!(
            with.next_row().unwrap().unwrap().1.class_true,
            Some(IsoClass::B)
        );
        assert!(with.next_row().is_err());
        let mut without = DriveReader::new(path, text.as_bytes())
            .unwrap()
            .without_truth();
        for t in [0.0, 0.005] {
            let (_, s) = without.next_row().unwrap().unwrap();
            assert_eq!((s.m.t_s, s.m.f_damper_n), (t, 8.0));
            assert_eq!((s.z_r_true_m, s.class_true), (None, None));
        }
        assert!(without.next_row().unwrap().is_none());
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

    const CORNER_HEADER: &str = "t_s,v_mps,z_s,z_us,z_def,zdd_s,zdd_us,f_damper,corner";

    fn row(t: f64, corner: &str) -> String {
        format!("{t},10,0.01,0.002,0.008,0.1,0.2,5,{corner}\n")
    }

    fn rows_of(text: &str) -> Result<Vec<(Option<Corner>, f64)>, CsvError> {
        let mut r = DriveReader::new(Path::new("four.csv"), text.as_bytes())?;
        let mut out = Vec::new();
        while let Some((c, s)) = r.next_row()? {
            out.push((c, s.m.t_s));
        }
        Ok(out)
    }

    #[test]
    fn corners_share_time_grouped_by_time_or_by_corner() {
        let mut by_time = format!("{CORNER_HEADER}\n");
        let mut by_corner = format!("{CORNER_HEADER}\n");
        for k in 0..3 {
            for c in ["FL", "RR"] {
                by_time.push_str(&row(k as f64 * 0.005, c));
            }
        }
        for c in ["RR", "FL"] {
            for k in 0..3 {
                by_corner.push_str(&row(k as f64 * 0.005, c));
            }
        }
        let a = rows_of(&by_time).unwrap();
        let b = rows_of(&by_corner).unwrap();
        assert_eq!(a.len(), 6);
        assert_eq!(a[1], (Some(Corner::RR), 0.0));
        assert_eq!(b[0], (Some(Corner::RR), 0.0));
        let per_corner = |rows: &[(Option<Corner>, f64)], c| {
            rows.iter()
                .filter(|(k, _)| *k == Some(c))
                .map(|(_, t)| *t)
                .collect::<Vec<_>>()
        };
        for c in [Corner::FL, Corner::RR] {
            assert_eq!(per_corner(&a, c), per_corner(&b, c));
        }
    }

    #[test]
    fn bad_corner_rows_name_file_and_line() {
        let cases: [(&[(f64, &str)], &str); 3] = [
            (
                &[(0.0, "FL"), (0.0, "XX")],
                "four.csv:3: column 'corner': 'XX' is not a corner (expected FL, FR, RL or RR)",
            ),
            (
                &[(0.0, "FL"), (0.0, "FR"), (0.0, "FL")],
                "four.csv:4: corner FL at t_s = 0 again (first at line 2)",
            ),
            (
                &[(0.01, "RL"), (0.0, "FL"), (0.005, "RL")],
                "four.csv:4: column 't_s': 0.005 does not increase (previous row of corner RL 0.01)",
            ),
        ];
        for (rows, want) in cases {
            let body: String = rows.iter().map(|&(t, c)| row(t, c)).collect();
            let e = rows_of(&format!("{CORNER_HEADER}\n{body}"))
                .unwrap_err()
                .to_string();
            assert!(e.starts_with(want), "{e}");
        }
    }

    #[test]
    fn a_one_corner_reader_refuses_a_second_corner() {
        let two = format!("{CORNER_HEADER}\n{}{}", row(0.0, "FL"), row(0.0, "RR"));
        let mut r = DriveReader::new(Path::new("four.csv"), two.as_bytes()).unwrap();
        assert!(r.next_sample().unwrap().is_some());
        let e = r.next_sample().unwrap_err().to_string();
        assert!(e.contains("a drive of FL and RR"), "{e}");
        // One corner in a corner column is a one-corner recording.
        let one = format!("{CORNER_HEADER}\n{}{}", row(0.0, "RL"), row(0.005, "RL"));
        let mut r = DriveReader::new(Path::new("one.csv"), one.as_bytes()).unwrap();
        assert!(r.next_sample().unwrap().is_some());
        assert!(r.next_sample().unwrap().is_some());
        assert!(r.next_sample().unwrap().is_none());
    }

    /// A drive file of `rows` steps `dt` apart in a folder of its own, with the rows of the
    /// `corners` that `keep` (step, corner) lets through.
    fn corner_drive_file(
        name: &str,
        rows: usize,
        dt: f64,
        corners: &[&str],
        keep: impl Fn(usize, &str) -> bool,
    ) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("roadprof-csv-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(format!("{name}.csv"));
        let mut text = format!("{CORNER_HEADER}\n");
        for k in 0..rows {
            for c in corners {
                if keep(k, c) {
                    text.push_str(&row(k as f64 * dt, c));
                }
            }
        }
        std::fs::write(&path, text).unwrap();
        path
    }

    #[test]
    fn the_rate_probe_reads_the_first_corner_and_a_different_set_rate_is_refused() {
        let path = corner_drive_file("rate", 100, 0.01, &["FL", "RL"], |_, _| true);
        assert_eq!(csv_sample_rate(&path).unwrap(), Some(100.0));
        std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
        assert_eq!(rate_for_drive(0.0, 100.0), Ok(100.0));
        assert_eq!(rate_for_drive(200.0, 200.5), Ok(200.0));
        let refused = rate_for_drive(1000.0, 200.0).unwrap_err();
        assert!(
            refused.contains("200.0 Hz") && refused.contains("1000 Hz"),
            "{refused}"
        );
    }

    #[test]
    fn a_drive_of_corners_splits_and_reports_a_corner_that_ends_early() {
        let path = corner_drive_file("four", 400, 0.005, &["FL", "FR", "RL", "RR"], |k, c| {
            c != "RR" || k < 200
        });
        let dir = path.parent().unwrap().to_path_buf();
        assert_eq!(count_corners(&path).unwrap(), Some(4));
        let mut drives = read_drive_corners(&path).unwrap();
        assert_eq!(drives.names(), "FL, FR, RL, RR");
        assert_eq!(drives.stats.rows, 3 * 400 + 200);
        let early = drives.early_ends();
        assert_eq!(early.len(), 1, "{early:?}");
        assert!(
            early[0].starts_with("corner RR ends at t_s = 0.995 s after 200 rows"),
            "{early:?}"
        );
        let rr = drives.take(&path, Some(Corner::RR)).unwrap();
        assert_eq!(rr.samples.len(), 200);
        assert!((rr.sample_rate_hz - 200.0).abs() < 1e-6);
        let e = drives
            .take(&path, Some(Corner::RR))
            .unwrap_err()
            .to_string();
        assert!(
            e.ends_with("no rows of corner RR; the file has FL, FR, RL"),
            "{e}"
        );
        let e = read_drive(&path).unwrap_err().to_string();
        assert!(e.contains("a drive of FL, FR, RL, RR"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_corner_column_comes_first_when_asked_for() {
        let e = Estimate {
            t_s: 0.5,
            ..Estimate::default()
        };
        let mut one = EstimateWriter::new(Vec::new()).unwrap();
        one.write(&e).unwrap();
        let one = String::from_utf8(one.finish().unwrap()).unwrap();
        let mut four = EstimateWriter::with_corner_column(Vec::new()).unwrap();
        four.write_corner(Corner::RL, &e).unwrap();
        let four = String::from_utf8(four.finish().unwrap()).unwrap();
        let prefixed: String = one
            .lines()
            .zip(["corner", "RL"])
            .map(|(l, c)| format!("{c},{l}\n"))
            .collect();
        assert_eq!(four, prefixed);
    }

    /// A drive text of `n` rows (more than a read-ahead batch when `n` is large).
    fn long_drive(n: usize) -> String {
        let mut text = String::from("t_s,v_mps,z_s,z_us,z_def,zdd_s,zdd_us,f_damper\n");
        for i in 0..n {
            let t = i as f64 * 0.005;
            text.push_str(&format!("{t},10,{},0,0,0.1,-0.2,{}\n", t.sin(), i % 7));
        }
        text
    }

    #[test]
    fn reading_ahead_gives_the_rows_and_the_first_error_in_file_order() {
        let n = 2 * READ_AHEAD_BATCH + 17;
        let mut text = long_drive(n);
        let direct = parse(&text).unwrap();
        let ahead = |text: String| {
            let reader = DriveReader::new(Path::new("drive.csv"), std::io::Cursor::new(text));
            let mut feed = ReadAhead::spawn(reader.unwrap());
            let mut rows = Vec::new();
            let end = loop {
                match feed.next_row() {
                    Ok(Some((_, s))) => rows.push(s),
                    Ok(None) => break None,
                    Err(e) => break Some(e.to_string()),
                }
            };
            let stats = feed.finish().unwrap().stats();
            (rows, end, stats)
        };
        let (rows, end, stats) = ahead(text.clone());
        assert_eq!(rows, direct);
        assert_eq!((end, stats.rows), (None, n as u64));
        // A bad row after more than a batch: every row before it, then its error, line named.
        text.push_str("99,10,x,0,0,0,0,0\n");
        let (rows, end, _) = ahead(text);
        assert_eq!(rows, direct);
        let e = end.unwrap();
        assert!(
            e.contains(&format!("drive.csv:{}", n + 2)) && e.contains("'x'"),
            "{e}"
        );
        // Dropped half-way: the reading thread stops, nothing hangs.
        let reader = DriveReader::new(Path::new("d.csv"), std::io::Cursor::new(long_drive(n)));
        let mut feed = ReadAhead::spawn(reader.unwrap());
        assert!(feed.next_row().unwrap().is_some());
        drop(feed);
    }

    /// A writer whose output fails after `budget` bytes.
    struct Failing {
        budget: usize,
    }

    impl Write for Failing {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            if buf.len() > self.budget {
                return Err(std::io::Error::other("disk full"));
            }
            self.budget -= buf.len();
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn writing_behind_gives_the_same_bytes_and_the_write_error() {
        let estimates: Vec<Estimate> = parse(&long_drive(5000))
            .unwrap()
            .iter()
            .map(|s| Estimate {
                t_s: s.m.t_s,
                v_mps: s.m.v_mps,
                road: RoadOutput {
                    z_r_hat_m: s.m.z_s_m,
                    valid: true,
                },
                ..Estimate::default()
            })
            .collect();
        let mut direct = EstimateWriter::with_corner_and_preview_columns(Vec::new()).unwrap();
        let mut behind = WriteBehind::spawn(
            EstimateWriter::with_corner_and_preview_columns(Vec::new()).unwrap(),
        );
        for (i, e) in estimates.iter().enumerate() {
            let (corner, preview) = (Corner::ALL[i % 4], (i % 3 == 0).then_some(0.01));
            direct
                .write_corner_preview(corner, e, preview, Some(IsoClass::C))
                .unwrap();
            behind
                .write_corner_preview(corner, e, preview, Some(IsoClass::C))
                .unwrap();
        }
        assert_eq!(behind.finish().unwrap(), direct.finish().unwrap());
        // An output that fails: the error comes back, from a later write or from finish.
        let mut failing =
            WriteBehind::spawn(EstimateWriter::new(Failing { budget: 4000 }).unwrap());
        let mut failed = estimates.iter().any(|e| failing.write(e).is_err());
        failed |= failing.finish().is_err();
        assert!(failed, "the write error was lost");
    }
}
