//! Property tests of the Zenoh JSON a remote subscriber decodes: arbitrary bytes never panic,
//! an error says where the JSON is wrong (line and column) or which version it found, and what
//! decodes re-encodes to the same message.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a failed unwrap is a failed test

use proptest::prelude::*;
use roadprof_proto::zenoh::{
    DecodeError, WIRE_VERSION, decode_road, decode_state, encode_road, encode_state,
};

/// A JSON value for a field: of the right type or not.
fn value() -> impl Strategy<Value = String> {
    prop_oneof![
        (0u64..u64::MAX).prop_map(|i| i.to_string()),
        (-1.0e12f64..1.0e12).prop_map(|x| format!("{x:?}")),
        prop::sample::select(vec![
            "null",
            "true",
            "1",
            "0",
            "-1",
            "2",
            "\"FL\"",
            "\"RR\"",
            "\"XX\"",
            "\"A\"",
            "\"H\"",
            "\"I\"",
            "\"ok\"",
            "\"settling\"",
            "\"standing\"",
            "\"invalid\"",
            "\"bad\"",
            "[]",
            "{}",
            "1e999",
            "\"car\"",
            "\"\"",
            "18446744073709551616",
            "-0.0",
        ])
        .prop_map(str::to_string),
    ]
}

/// A JSON object with the message fields (each sometimes missing, sometimes of the wrong type)
/// and, sometimes, an unknown one.
fn message(fields: &'static [&'static str]) -> impl Strategy<Value = String> {
    (
        prop::collection::vec((any::<bool>(), value()), fields.len()),
        any::<bool>(),
        any::<bool>(),
    )
        .prop_map(move |(vals, v_ok, extra)| {
            let mut parts = Vec::new();
            for (name, (present, v)) in fields.iter().zip(vals) {
                if *name == "v" && v_ok {
                    parts.push(format!("\"v\":{WIRE_VERSION}"));
                } else if present {
                    parts.push(format!("\"{name}\":{v}"));
                }
            }
            if extra {
                parts.push("\"added_later\":[1,2]".into());
            }
            format!("{{{}}}", parts.join(","))
        })
}

const STATE_FIELDS: &[&str] = &[
    "v",
    "vehicle",
    "corner",
    "seq",
    "t_s",
    "distance_m",
    "speed_mps",
    "class",
    "gd_n0_m3",
    "freq_hz",
    "amplitude_m",
    "confidence",
    "status",
    "stamp_ns",
];
const ROAD_FIELDS: &[&str] = &["v", "vehicle", "corner", "seq", "t_s", "z_r_m"];

fn check_error(e: &DecodeError) -> Result<(), TestCaseError> {
    let msg = e.to_string();
    match e {
        DecodeError::Json(_) => {
            prop_assert!(msg.contains("line") && msg.contains("column"), "{msg}")
        }
        DecodeError::Version { found } => {
            prop_assert!(*found != WIRE_VERSION);
            prop_assert!(msg.contains(&found.to_string()), "{msg}");
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 1024, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..300)) {
        if let Err(e) = decode_state(&bytes) {
            check_error(&e)?;
        }
        if let Err(e) = decode_road(&bytes) {
            check_error(&e)?;
        }
    }

    #[test]
    fn state_json_decodes_and_reencodes_or_says_where(text in message(STATE_FIELDS)) {
        match decode_state(text.as_bytes()) {
            Ok(m) => {
                let again = decode_state(encode_state(&m).as_bytes()).unwrap();
                prop_assert_eq!(&again, &m);
                // JSON has no NaN: unknown numbers travel as null.
                for x in [m.gd_n0_m3, m.freq_hz, m.amplitude_m].into_iter().flatten() {
                    prop_assert!(x.is_finite());
                }
            }
            Err(e) => check_error(&e)?,
        }
    }

    #[test]
    fn road_json_decodes_and_reencodes_or_says_where(text in message(ROAD_FIELDS)) {
        match decode_road(text.as_bytes()) {
            Ok(m) => prop_assert_eq!(decode_road(encode_road(&m).as_bytes()).unwrap(), m),
            Err(e) => check_error(&e)?,
        }
    }
}
