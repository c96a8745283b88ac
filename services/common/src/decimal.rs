//! Parsing of decimal numbers as a drive CSV writes them, exactly as `str::parse::<f64>` does
//! but in a fraction of its time.
//!
//! A sensor value such as `-0.012345678` or `1.5e-3` has few significant digits and a small
//! decimal exponent. Then its integer mantissa m (< 2⁵³) and 10^|e| (|e| ≤ 22) are both exact
//! doubles, and one IEEE multiplication or division of the two is the correctly rounded value
//! (Clinger's fast path): the same bits the standard parser gives. Everything else (more digits,
//! larger exponents, `nan`, `inf`, text that is not a number) goes to the standard parser, so
//! what is accepted, what is refused and every value are those of `str::parse::<f64>`.
//!
//! The standard parser validates, classifies and dispatches before its own fast path; on the
//! replay's 600 k rows of 10 columns that was the largest part of reading the CSV.

/// Exact powers of ten up to 10²², the largest exactly representable as a double.
const POW10: [f64; 23] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
    1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
];

/// Largest mantissa the fast path takes (2⁵³: every integer up to it is an exact double).
const MAX_EXACT_MANTISSA: u64 = 1 << 53;

/// Most digits gathered into the mantissa: 19 decimal digits always fit in a `u64`.
const MAX_DIGITS: usize = 19;

/// `text` as a double, with the result and the errors of `str::parse::<f64>` (bit for bit).
pub fn parse_f64(text: &[u8]) -> Option<f64> {
    fast_path(text).or_else(|| std::str::from_utf8(text).ok()?.parse::<f64>().ok())
}

/// The fast path: `[+-]digits[.digits][(e|E)[+-]digits]` with at least one mantissa digit,
/// at most [`MAX_DIGITS`] of them, a mantissa below 2⁵³ and a decimal exponent within ±22.
/// `None` for anything else, which the caller hands to the standard parser.
fn fast_path(text: &[u8]) -> Option<f64> {
    let mut i = 0;
    let negative = minus_sign(text, &mut i);
    let mut mantissa = 0u64;
    let digits = gather_digits(text, &mut i, &mut mantissa);
    let mut fraction_digits = 0usize;
    if text.get(i) == Some(&b'.') {
        i += 1;
        fraction_digits = gather_digits(text, &mut i, &mut mantissa);
    }
    let total = digits + fraction_digits;
    if total == 0 || total > MAX_DIGITS {
        return None;
    }
    let mut exponent = -(fraction_digits as i64);
    if let Some(b'e' | b'E') = text.get(i) {
        i += 1;
        let exp_negative = minus_sign(text, &mut i);
        let mut e = 0u64;
        // More than 4 exponent digits is far outside the fast path's ±22 (and the digits
        // gathered could have wrapped): the standard parser takes it.
        let exp_digits = gather_digits(text, &mut i, &mut e);
        if exp_digits == 0 || exp_digits > 4 {
            return None;
        }
        let e = e as i64;
        exponent += if exp_negative { -e } else { e };
    }
    if i != text.len() || mantissa > MAX_EXACT_MANTISSA {
        return None;
    }
    let m = mantissa as f64;
    let value = match exponent {
        0 => m,
        1..=22 => m * POW10[exponent as usize],
        -22..=-1 => m / POW10[(-exponent) as usize],
        _ => return None,
    };
    Some(if negative { -value } else { value })
}

/// Whether `text` has a sign at `*i` that is `-` (a `+` or `-` is stepped over).
fn minus_sign(text: &[u8], i: &mut usize) -> bool {
    match text.get(*i) {
        Some(b'-') => {
            *i += 1;
            true
        }
        Some(b'+') => {
            *i += 1;
            false
        }
        _ => false,
    }
}

/// Appends the decimal digits of `text` from `*i` on to `mantissa` (wrapping: the caller
/// refuses more than [`MAX_DIGITS`]), moves `*i` past them and returns how many there were.
fn gather_digits(text: &[u8], i: &mut usize, mantissa: &mut u64) -> usize {
    let start = *i;
    while let Some(&b) = text.get(*i) {
        let d = b.wrapping_sub(b'0');
        if d > 9 {
            break;
        }
        *mantissa = mantissa.wrapping_mul(10).wrapping_add(u64::from(d));
        *i += 1;
    }
    *i - start
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn same_as_std(text: &str) {
        let ours = parse_f64(text.as_bytes());
        let std = text.parse::<f64>().ok();
        match (ours, std) {
            (Some(a), Some(b)) => assert!(
                a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()),
                "{text:?}: {a:e} against the standard parser's {b:e}"
            ),
            (None, None) => {}
            _ => panic!("{text:?}: {ours:?} against the standard parser's {std:?}"),
        }
    }

    #[test]
    fn the_forms_a_csv_holds_and_the_edge_cases_read_as_the_standard_parser_reads_them() {
        for text in [
            "0",
            "-0",
            "+0",
            "0.0",
            "-0.0",
            "1",
            "-1",
            "0.5",
            ".5",
            "5.",
            "-.5",
            "+.5",
            "1e3",
            "1E3",
            "1e+3",
            "1e-3",
            "-1.5e-3",
            "1.25e22",
            "1e23",
            "1e-22",
            "1e-23",
            "3.14159",
            "0.000123456789",
            "-1234567.890123",
            "9007199254740992",
            "9007199254740993",
            "12345678901234567890",
            "1234567890123456789",
            "0.1234567890123456789",
            "00000000000000000000001",
            "1e",
            "1e+",
            "e3",
            ".",
            "-",
            "+",
            "",
            " 1",
            "1 ",
            "1,5",
            "1.2.3",
            "--1",
            "1e99999",
            "1e-99999",
            "nan",
            "NaN",
            "inf",
            "-inf",
            "infinity",
            "0x10",
            "1_000",
            "١",
        ] {
            same_as_std(text);
        }
    }

    #[test]
    fn the_numbers_a_drive_csv_holds_take_the_fast_path() {
        for text in ["12.345", "-0.0123456789", "1.5e-3", "-29493.25", "0", "7"] {
            assert!(fast_path(text.as_bytes()).is_some(), "{text}");
        }
    }

    proptest! {
        #[test]
        fn every_double_written_any_common_way_reads_back_as_the_standard_parser_reads_it(
            bits in any::<u64>(),
            scale in -30i32..30,
            precision in 0usize..20,
        ) {
            let x = f64::from_bits(bits);
            let y = if x.is_finite() { (x.fract() + (bits % 1000) as f64) * 10f64.powi(scale) } else { 1.0 };
            for text in [
                format!("{x}"),
                format!("{y}"),
                format!("{y:.precision$}"),
                format!("{y:e}"),
                format!("{y:.precision$e}"),
                format!("{}", y as f32),
            ] {
                same_as_std(&text);
            }
        }

        #[test]
        fn arbitrary_short_text_is_accepted_and_refused_as_the_standard_parser_does(
            text in "[-+0-9.eE]{0,12}",
        ) {
            same_as_std(&text);
        }
    }
}
