//! Missing samples found from the time stamps: what both observers do about a dropped row or a
//! logger pause (a step in `t_s` of more than [`GAP_PERIODS`] sample periods).

/// A step in time longer than this many sample periods means samples are missing.
pub(crate) const GAP_PERIODS: f64 = 1.5;

/// Up to this many missing samples in a row are predicted through; after a longer gap the
/// state starts afresh (outputs invalid while it settles, counted as a reset). Measured with the
/// Kalman observer on a simulated urban drive (sedan, realistic noise) with rows cut out at
/// 100 s, the largest road error in the next 60 s against 2.7 cm without a gap: one missing
/// sample 8.1 cm stepped over, 2.6 cm predicted through; 3 to 190 missing, 12 cm to 1.7 m
/// predicted through, 3 cm to 0.9 m restarted, 13 cm to 1.1 m stepped over. Those errors are in
/// the absolute height and decay with the slow common mode (tens of seconds), below the
/// classifier's band; the restart at least keeps the jump out of the class.
pub(crate) const MAX_PREDICTED_GAP: u64 = 2;

/// The time of the previous sample, to count the samples missing before each new one.
#[derive(Debug, Clone, Copy)]
pub(crate) struct GapWatch {
    t_prev: f64,
    sample_rate_hz: f64,
}

impl GapWatch {
    /// A watch for samples at `sample_rate_hz`, before its first sample.
    pub(crate) fn new(sample_rate_hz: f64) -> GapWatch {
        GapWatch {
            t_prev: f64::NAN,
            sample_rate_hz,
        }
    }

    /// How many samples are missing between the previous sample and one at `t_s` (0 for the
    /// first). A sample without a time breaks the chain: no gap is judged across it.
    pub(crate) fn missing_before(&mut self, t_s: f64) -> u64 {
        let step = t_s - self.t_prev;
        self.t_prev = t_s;
        if step > GAP_PERIODS / self.sample_rate_hz {
            let periods = step * self.sample_rate_hz;
            (periods.round() as u64).saturating_sub(1)
        } else {
            0
        }
    }
}
