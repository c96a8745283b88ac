//! Samples at increasing distances onto an equally spaced distance grid (linear interpolation
//! between consecutive samples), streaming and allocation-free: what the IRI meter and the
//! rear-axle preview need of a road estimated at the sample rate.

/// The grid 0, dx, 2dx, … filled from samples `(x, z)` in order of distance.
#[derive(Debug, Clone, Copy)]
pub struct DistanceGrid {
    dx_m: f64,
    /// Index of the next grid point to emit.
    next: u64,
    /// The last sample taken.
    last: Option<(f64, f64)>,
}

impl DistanceGrid {
    /// A grid of step `dx_m` (> 0, checked by the caller).
    pub fn new(dx_m: f64) -> DistanceGrid {
        DistanceGrid {
            dx_m,
            next: 0,
            last: None,
        }
    }

    /// Grid step, m.
    pub fn dx_m(&self) -> f64 {
        self.dx_m
    }

    /// Grid points emitted so far (the next one's index).
    pub fn points(&self) -> u64 {
        self.next
    }

    /// The last sample taken, (distance, value).
    pub fn last(&self) -> Option<(f64, f64)> {
        self.last
    }

    /// Takes the sample `z` at distance `x` and calls `out(index, value)` for every grid point
    /// up to `x` not yet emitted, interpolated from the previous sample (the first sample
    /// fills every point up to it). A sample behind the last one is ignored.
    pub fn push(&mut self, x: f64, z: f64, mut out: impl FnMut(u64, f64)) {
        let (x0, z0) = self.last.unwrap_or((x, z));
        if x < x0 {
            return;
        }
        while (self.next as f64) * self.dx_m <= x {
            let xi = self.next as f64 * self.dx_m;
            let f = if x > x0 {
                ((xi - x0) / (x - x0)).clamp(0.0, 1.0)
            } else {
                1.0
            };
            out(self.next, z0 + f * (z - z0));
            self.next += 1;
        }
        self.last = Some((x, z));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_interpolate_between_samples_and_come_once() {
        let mut g = DistanceGrid::new(0.5);
        let mut got = Vec::new();
        g.push(0.2, 1.0, |i, z| got.push((i, z)));
        g.push(1.2, 2.0, |i, z| got.push((i, z)));
        g.push(1.0, 9.0, |i, z| got.push((i, z))); // behind: ignored
        g.push(1.2, 3.0, |i, z| got.push((i, z))); // same place: nothing new
        assert_eq!(got.len(), 3);
        assert_eq!(got[0], (0, 1.0));
        assert!((got[1].1 - 1.3).abs() < 1e-12 && (got[2].1 - 1.8).abs() < 1e-12);
        assert_eq!(g.last(), Some((1.2, 3.0)));
    }
}

/// `n` ≥ 2 points log-spaced from `lo` to `hi` (> 0), and where a value falls between them:
/// the speed tables of the Kalman design and of the observer's pass in the spatial classifier.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct LogGrid {
    log_lo: f64,
    dlog: f64,
    n: usize,
}

impl LogGrid {
    /// The grid from `lo` to `hi` with `n` points (checked by the caller).
    pub(crate) fn new(lo: f64, hi: f64, n: usize) -> LogGrid {
        let log_lo = lo.ln();
        LogGrid {
            log_lo,
            dlog: (hi.ln() - log_lo) / (n - 1) as f64,
            n,
        }
    }

    /// Number of points.
    pub(crate) fn len(&self) -> usize {
        self.n
    }

    /// Point `i`.
    pub(crate) fn point(&self, i: usize) -> f64 {
        (self.log_lo + self.dlog * i as f64).exp()
    }

    /// Index of the point at or below |x| and the weight of the one above it, linear in
    /// log x; clamped to the end points beyond them.
    pub(crate) fn locate(&self, x: f64) -> (usize, f64) {
        let last = self.n - 1;
        let u = ((x.abs().max(1e-9).ln() - self.log_lo) / self.dlog).clamp(0.0, last as f64);
        let i = (u.floor() as usize).min(last.saturating_sub(1));
        (i, (u - i as f64).clamp(0.0, 1.0))
    }
}

#[cfg(test)]
mod log_grid_tests {
    use super::LogGrid;

    #[test]
    fn a_value_is_located_between_its_two_points_in_log() {
        let g = LogGrid::new(0.5, 80.0, 48);
        assert_eq!(g.len(), 48);
        assert!((g.point(0) - 0.5).abs() < 1e-12 && (g.point(47) - 80.0).abs() < 1e-9);
        let (i, w) = g.locate((g.point(10) * g.point(11)).sqrt());
        assert_eq!(i, 10);
        assert!((w - 0.5).abs() < 1e-9, "{w}");
        assert_eq!(g.locate(0.01), (0, 0.0));
        assert_eq!(g.locate(1e6), (46, 1.0));
        assert_eq!(g.locate(-g.point(3)).0, 3);
    }
}
