//! Property tests of the service inputs a user or another program writes: the drive CSV and
//! the boot TOML. Arbitrary input never panics, and every error names the file (and, for a
//! row of the CSV, its line and column).

#![allow(clippy::unwrap_used, clippy::expect_used)] // a failed unwrap is a failed test

use std::io::Cursor;
use std::path::Path;

use proptest::prelude::*;
use roadprof_service::config::{BootConfig, ConfigError};
use roadprof_service::csv_io::{CsvError, DriveReader, REQUIRED_COLUMNS};

const FILE: &str = "drive.csv";

/// Reads every row of `bytes` as a drive CSV: the rows read, or the first error.
fn read_all(bytes: &[u8]) -> Result<Vec<f64>, CsvError> {
    let mut reader = DriveReader::new(Path::new(FILE), Cursor::new(bytes))?;
    let mut times = Vec::new();
    // One row per line at most: the loop ends.
    while let Some(s) = reader.next_sample()? {
        times.push(s.m.t_s);
        assert!(times.len() <= bytes.len(), "more rows than bytes");
    }
    assert_eq!(reader.stats().rows as usize, times.len());
    Ok(times)
}

/// The line an error names, if it is about one line.
fn line_of(e: &CsvError) -> Option<u64> {
    match e {
        CsvError::FieldCount { line, .. }
        | CsvError::NotNumeric { line, .. }
        | CsvError::BadClass { line, .. }
        | CsvError::TimeNotIncreasing { line, .. } => Some(*line),
        CsvError::MissingColumn { .. } | CsvError::DuplicateColumn { .. } => Some(1),
        _ => None,
    }
}

/// A field of a data row: mostly numbers, sometimes what a broken file holds.
fn field() -> impl Strategy<Value = String> {
    prop_oneof![
        8 => (-1.0e3f64..1.0e3).prop_map(|x| x.to_string()),
        1 => Just(String::new()),
        1 => prop::sample::select(vec![
            "nan", "inf", "-inf", "NaN", "1e400", "-", "A", "h", "x", "1,5", " 2 ", "0x10", "\u{e9}",
        ])
        .prop_map(str::to_string),
        1 => "[ -~]{0,6}",
    ]
}

/// A CSV made of a header of known and unknown column names and rows of [`field`]s, with a
/// row's field count sometimes off by one.
fn table() -> impl Strategy<Value = (Vec<String>, Vec<Vec<String>>)> {
    let names = prop::collection::vec(
        prop::sample::select(vec![
            "t_s",
            "v_mps",
            "z_s",
            "z_us",
            "z_def",
            "zdd_s",
            "zdd_us",
            "f_damper",
            "z_r_true",
            "class_true",
            "extra",
            "",
        ]),
        0..14,
    );
    (names, 0usize..12).prop_flat_map(|(names, rows)| {
        let width = names.len();
        let row = prop::collection::vec(field(), width.saturating_sub(1)..=width + 1);
        (
            Just(names.iter().map(|s| s.to_string()).collect::<Vec<_>>()),
            prop::collection::vec(row, rows),
        )
    })
}

/// A header that always has every required column, in a random order, plus the truth columns.
fn good_header() -> impl Strategy<Value = Vec<String>> {
    let mut names: Vec<String> = REQUIRED_COLUMNS.iter().map(|s| s.to_string()).collect();
    names.push("z_r_true".into());
    names.push("class_true".into());
    Just(names).prop_shuffle()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn csv_arbitrary_bytes_never_panic_and_errors_name_the_file(
        bytes in prop::collection::vec(any::<u8>(), 0..400)
    ) {
        if let Err(e) = read_all(&bytes) {
            let text = e.to_string();
            prop_assert!(text.starts_with(FILE), "{text}");
        }
    }

    #[test]
    fn csv_broken_tables_fail_at_a_named_line_and_column((names, rows) in table()) {
        let mut text = names.join(",");
        text.push('\n');
        for r in &rows {
            text.push_str(&r.join(","));
            text.push('\n');
        }
        match read_all(text.as_bytes()) {
            Ok(times) => {
                prop_assert!(times.windows(2).all(|w| w[0] < w[1]), "{times:?}");
                prop_assert!(times.iter().all(|t| t.is_finite()));
            }
            Err(e) => {
                let msg = e.to_string();
                if let Some(line) = line_of(&e) {
                    prop_assert!((1..=rows.len() as u64 + 1).contains(&line), "{msg}");
                    let at = format!("{FILE}:{line}: ");
                    prop_assert!(msg.starts_with(&at), "{msg}");
                } else {
                    prop_assert!(msg.starts_with(FILE), "{msg}");
                }
                if let CsvError::NotNumeric { column, .. } = &e {
                    prop_assert!(names.iter().any(|n| n == column), "{msg}");
                    prop_assert!(msg.contains(&format!("column '{column}'")), "{msg}");
                }
            }
        }
    }

    #[test]
    fn csv_good_header_any_column_order_reads_every_valid_row(
        names in good_header(),
        rows in prop::collection::vec(prop::collection::vec(-10.0f64..10.0, 10), 1..20),
    ) {
        let mut text = names.join(",");
        text.push('\n');
        for (i, r) in rows.iter().enumerate() {
            let fields: Vec<String> = names
                .iter()
                .zip(r)
                .map(|(n, v)| match n.as_str() {
                    "t_s" => format!("{}", i as f64 * 0.005),
                    "class_true" => "C".to_string(),
                    _ => v.to_string(),
                })
                .collect();
            text.push_str(&fields.join(","));
            text.push('\n');
        }
        let times = read_all(text.as_bytes()).unwrap();
        prop_assert_eq!(times.len(), rows.len());
    }
}

/// A value of a boot-config key: of the right type or not.
fn toml_value() -> impl Strategy<Value = String> {
    prop_oneof![
        (-5i64..100_000).prop_map(|i| i.to_string()),
        (-1.0e6f64..1.0e6).prop_map(|x| format!("{x:?}")),
        prop::sample::select(vec![
            "true",
            "false",
            "\"\"",
            "\"car\"",
            "\"csv:drive.csv\"",
            "\"sim\"",
            "\"max\"",
            "\"paper\"",
            "\"kalman\"",
            "\"nope\"",
            "[]",
            "{}",
            "nan",
            "inf",
            "-0.0",
            "\"1.5x\"",
            "\"sedan\"",
            "\"/abs/vehicle.toml\"",
            "\"spatial\"",
        ])
        .prop_map(str::to_string),
        "\"[ -!#-~]{0,12}\"",
    ]
}

/// A boot TOML of the real sections and keys (and a few that do not exist).
fn boot_toml() -> impl Strategy<Value = String> {
    let section = prop::sample::select(vec![
        "pipeline",
        "iceoryx2",
        "acquisition",
        "supervisor",
        "gateway",
        "gateway.http",
        "gateway.zenoh",
        "nosuch",
    ]);
    let key = prop::sample::select(vec![
        "vehicle_id",
        "vehicle",
        "corners",
        "observer",
        "classifier",
        "methods",
        "prefix",
        "config_file",
        "source",
        "rate",
        "sample_rate_hz",
        "duration_s",
        "seed",
        "scenario",
        "noise",
        "bin_dir",
        "restart_initial_ms",
        "restart_max_ms",
        "stable_after_s",
        "lossless",
        "segment_s",
        "classes",
        "speed_kmh",
        "wheelbase_m",
        "log_level",
        "root_path",
        "listen",
        "token",
        "mode",
        "unknown_key",
    ]);
    prop::collection::vec(
        (section, prop::collection::vec((key, toml_value()), 0..5)),
        0..5,
    )
    .prop_map(|sections| {
        let mut text = String::new();
        for (name, entries) in sections {
            text.push_str(&format!("[{name}]\n"));
            for (k, v) in entries {
                text.push_str(&format!("{k} = {v}\n"));
            }
        }
        text
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn boot_toml_arbitrary_text_never_panics_and_errors_name_the_file(text in "\\PC{0,200}") {
        if let Err(e) = BootConfig::parse(&text, Path::new("roadprof.toml")) {
            prop_assert!(e.to_string().starts_with("roadprof.toml: "), "{e}");
        }
    }

    #[test]
    fn boot_toml_of_real_keys_parses_or_names_the_key(text in boot_toml()) {
        match BootConfig::parse(&text, Path::new("roadprof.toml")) {
            Err(e) => {
                let msg = e.to_string();
                prop_assert!(msg.starts_with("roadprof.toml: "), "{msg}");
                // toml names the line of the offending key or value.
                prop_assert!(msg.contains("line "), "{msg}");
            }
            Ok(config) => {
                if let Err(e) = config.validate() {
                    let ConfigError::Invalid { key, .. } = &e else {
                        panic!("validate() gave {e:?}");
                    };
                    // `section.name` of a key the file can hold.
                    prop_assert!(key.contains('.') && !key.starts_with('.'), "{e}");
                }
            }
        }
    }
}
