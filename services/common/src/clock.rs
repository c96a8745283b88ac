//! The host-wide monotonic clock every message's `t_ns` is stamped with.

use iceoryx2_bb_posix::clock::{ClockType, Time};

/// Nanoseconds on `CLOCK_MONOTONIC` (shared by every process on the host, so differences
/// between processes' stamps are latencies). 0 if the clock cannot be read.
pub fn monotonic_ns() -> u64 {
    Time::now_with_clock(ClockType::Monotonic)
        .map(|t| t.as_duration().as_nanos() as u64)
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_and_close_to_std() {
        let a = monotonic_ns();
        let t = std::time::Instant::now();
        std::thread::sleep(std::time::Duration::from_millis(5));
        let b = monotonic_ns();
        let d = t.elapsed().as_nanos() as u64;
        assert!(a > 0 && b > a);
        // Both are CLOCK_MONOTONIC: the two intervals agree to well under a millisecond.
        assert!((b - a).abs_diff(d) < 1_000_000, "{} vs {d}", b - a);
    }
}
