//! Calendar dates of Unix times (UTC), for the time stamps reports and maps print: plain
//! arithmetic, so no date crate is needed.

/// A UTC calendar time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UtcTime {
    /// Year.
    pub year: i64,
    /// Month, 1–12.
    pub month: u32,
    /// Day of the month, 1–31.
    pub day: u32,
    /// Hour, 0–23.
    pub hour: u32,
    /// Minute, 0–59.
    pub minute: u32,
    /// Second, 0–59.
    pub second: u32,
}

/// The UTC calendar time of `secs` seconds since 1970-01-01T00:00:00Z.
pub fn utc_from_unix_s(secs: u64) -> UtcTime {
    let days = (secs / 86_400) as i64;
    let rem = (secs % 86_400) as u32;
    // Civil date from days since the epoch (Howard Hinnant's inverse of days-from-civil).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let month = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    UtcTime {
        year: yoe + era * 400 + i64::from(month <= 2),
        month,
        day,
        hour: rem / 3600,
        minute: rem % 3600 / 60,
        second: rem % 60,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_dates() {
        let t = |y, mo, d, h, mi, s| UtcTime {
            year: y,
            month: mo,
            day: d,
            hour: h,
            minute: mi,
            second: s,
        };
        assert_eq!(utc_from_unix_s(0), t(1970, 1, 1, 0, 0, 0));
        assert_eq!(utc_from_unix_s(951_782_400), t(2000, 2, 29, 0, 0, 0));
        assert_eq!(utc_from_unix_s(1_767_225_599), t(2025, 12, 31, 23, 59, 59));
        assert_eq!(utc_from_unix_s(1_781_526_743), t(2026, 6, 15, 12, 32, 23));
    }
}
