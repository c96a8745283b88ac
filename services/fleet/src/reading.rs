//! How the estimator reads the network's roads: the error of a 100 m segment's Gd(n0), split
//! into the part every vehicle on the same road shares and the part that is its own.
//!
//! # Why most of the error is shared
//! The real-world suite (`realworld_suite --smooth --segment-rows`, 30 seeds, the three
//! full-size cars on the same roads with their own sensor noise and calibrations) measured the
//! smoothed 100 m segments' error in class coordinate against the roads' nominal Gd(n0):
//! - its standard deviation is 0.09–0.12 of a class, and **98 % of its variance is common to
//!   the three cars** on the same 100 m: a finite stretch of a random road is rougher or smoother
//!   than its nominal level, and every reading of it sees that;
//! - what is each car's own (observer, calibration, noise) is a standard deviation of
//!   0.013–0.019, of which a constant per calibrated car of 0.005–0.008;
//! - neighbouring segments' errors correlate by 0.35–0.6, two apart by 0.1–0.3: the classifier
//!   reads a segment with road about it.
//!
//! So no number of vehicles averages the shared part away: a map's tile agrees with the nominal
//! class no better than the road itself reads. This module draws the shared part per road and
//! wheel track, the vehicle draws its own ([`crate::vehicle`]).
//!
//! # The model
//! A reading of road `r` on wheel track `k` over `[a, b]` m along it is off the road's nominal
//! class coordinate by `persistent(r) + mean of cells(r, k) over [a − m, b + m]`: `persistent`
//! ~ N(0, [`PERSISTENT_SD`]) is the road's own (its waviness read off by the prior on it, both
//! tracks alike); the cells, [`CELL_M`] long, are independent N(0, σ) per track, with σ such
//! that a 100 m reading has the standard deviation [`SEGMENT_SD`] in all; the margin `m` =
//! [`MARGIN_M`] makes neighbouring 100 m readings share about 0.4 of their cells' variance. The
//! two tracks of a road are independent realisations (their coherence is low in the band the
//! level is read in), which the suite, one track per car, could not measure.

use roadprof_estimator::sim::Rng;

use crate::vehicle::SEGMENT_M;

/// Standard deviation of a 100 m segment's shared error, class coordinate (log4 of Gd(n0)):
/// between the suite's in-class (0.092) and urban (0.120) drives.
pub const SEGMENT_SD: f64 = 0.11;
/// Standard deviation of the part of the shared error that is constant along a road.
pub const PERSISTENT_SD: f64 = 0.04;
/// Length of the independent cells of the shared error along a road, m.
pub const CELL_M: f64 = 10.0;
/// Road read beyond each end of a reading, m: how far about a segment the classifier looks.
pub const MARGIN_M: f64 = 30.0;
/// The wheel tracks of a road (left, right).
pub const TRACKS: usize = 2;

/// The shared error of readings of one road.
#[derive(Debug, Clone, PartialEq)]
pub struct RoadReading {
    persistent: f64,
    /// Per track, the cells from the road's `from` end.
    cells: [Vec<f64>; TRACKS],
}

impl RoadReading {
    /// The reading error of road `road` (index) of `length_m` in a network drawn from `seed`:
    /// its own random stream, so the same road reads the same for every vehicle.
    pub fn generate(seed: u64, road: usize, length_m: f64) -> RoadReading {
        let mut rng = Rng::stream(seed ^ 0x00EA_D1A6, road as u64 + 1);
        let persistent = PERSISTENT_SD * rng.gaussian();
        // A reading spans SEGMENT_M + 2 MARGIN_M of road: its mean of that many cells has the
        // variance σ² · CELL_M / span.
        let span_m = SEGMENT_M + 2.0 * MARGIN_M;
        let cell_sd =
            (SEGMENT_SD.powi(2) - PERSISTENT_SD.powi(2)).max(0.0).sqrt() * (span_m / CELL_M).sqrt();
        let n = (length_m.max(0.0) / CELL_M).ceil() as usize + 1;
        let cells = std::array::from_fn(|_| (0..n).map(|_| cell_sd * rng.gaussian()).collect());
        RoadReading { persistent, cells }
    }

    /// The shared error, class coordinate, of a reading of `[a_m, b_m]` (either order) along
    /// the road on `track` (0 left, 1 right; others read as the right): the road's persistent
    /// part plus the length-weighted mean of the cells over the reading and its margins,
    /// clamped to the road.
    pub fn error_over(&self, track: usize, a_m: f64, b_m: f64) -> f64 {
        let cells = &self.cells[track.min(TRACKS - 1)];
        let road_end = cells.len() as f64 * CELL_M;
        let (lo, hi) = (a_m.min(b_m), a_m.max(b_m));
        let (lo, hi) = ((lo - MARGIN_M).max(0.0), (hi + MARGIN_M).min(road_end));
        if hi.partial_cmp(&lo) != Some(std::cmp::Ordering::Greater) {
            return self.persistent;
        }
        let (mut sum, mut len) = (0.0, 0.0);
        let first = (lo / CELL_M).floor() as usize;
        for (k, cell) in cells.iter().enumerate().skip(first) {
            let (c0, c1) = (k as f64 * CELL_M, (k + 1) as f64 * CELL_M);
            if c0 >= hi {
                break;
            }
            let overlap = c1.min(hi) - c0.max(lo);
            if overlap > 0.0 {
                sum += overlap * cell;
                len += overlap;
            }
        }
        self.persistent + if len > 0.0 { sum / len } else { 0.0 }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn correlation(a: &[f64], b: &[f64]) -> f64 {
        let n = a.len() as f64;
        let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
        let cov: f64 = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum();
        let va: f64 = a.iter().map(|x| (x - ma).powi(2)).sum();
        let vb: f64 = b.iter().map(|y| (y - mb).powi(2)).sum();
        cov / (va * vb).sqrt()
    }

    #[test]
    fn readings_have_the_measured_spread_and_reach_their_neighbours() {
        // Many roads of 1 km: 100 m readings at 0, 100, 200 m ... on the left track.
        let (mut here, mut next, mut two_on, mut right) = (vec![], vec![], vec![], vec![]);
        for road in 0..400 {
            let r = RoadReading::generate(5, road, 1000.0);
            for k in 1..7 {
                let a = 100.0 * k as f64;
                here.push(r.error_over(0, a, a + 100.0));
                next.push(r.error_over(0, a + 100.0, a + 200.0));
                two_on.push(r.error_over(0, a + 200.0, a + 300.0));
                right.push(r.error_over(1, a, a + 100.0));
            }
        }
        let n = here.len() as f64;
        let sd = (here.iter().map(|x| x * x).sum::<f64>() / n).sqrt();
        assert!((0.095..0.125).contains(&sd), "sd {sd}");
        let lag1 = correlation(&here, &next);
        assert!((0.3..0.55).contains(&lag1), "lag 1 {lag1}");
        let lag2 = correlation(&here, &two_on);
        assert!((0.05..0.3).contains(&lag2), "lag 2 {lag2}");
        // The tracks share only the road's persistent part: (0.04 / 0.11)² ≈ 0.13.
        let tracks = correlation(&here, &right);
        assert!((0.0..0.3).contains(&tracks), "tracks {tracks}");
    }

    #[test]
    fn the_same_road_reads_the_same_and_a_reading_is_direction_free() {
        let a = RoadReading::generate(9, 3, 640.0);
        assert_eq!(a, RoadReading::generate(9, 3, 640.0));
        assert_ne!(a, RoadReading::generate(9, 4, 640.0));
        assert_eq!(a.error_over(1, 120.0, 220.0), a.error_over(1, 220.0, 120.0));
        // Past the road's end only the road is read; a reading of nothing is the persistent part.
        assert!(a.error_over(0, 600.0, 700.0).is_finite());
        assert!(a.error_over(0, 5000.0, 5100.0).is_finite());
    }
}
