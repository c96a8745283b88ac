//! Rear-axle preview: the road a front wheel has estimated, kept on the distance axis, so the
//! rear wheel of the same side can be told the road under it (and ahead of it) before it gets
//! there.
//!
//! Both wheels of a side drive the same road, the rear one a wheelbase `L` behind: when the
//! car's odometer reads `x`, the front wheel is at `x` and the rear one at `x − L`. The front
//! estimates are stored at their odometer distance on a fixed grid (so the lookup is correct at
//! any speed and at a stop); the rear wheel's road at time `t` is the stored road at
//! `x(t) − L`, and its preview `δ` metres ahead is the road at `x(t) − L + δ`, known while
//! `δ < L` minus what the front's estimator still holds back.

use std::collections::VecDeque;

use crate::dsp::DistanceGrid;
use crate::{EstimatorError, Result};

/// The front wheel's estimated road on an equally spaced distance grid, the last
/// `span_m` metres of it.
#[derive(Debug, Clone)]
pub struct RoadBehind {
    grid: DistanceGrid,
    /// Heights by grid index modulo the capacity.
    ring: Vec<f64>,
    /// Distance of the first height pushed: nothing before it was estimated.
    first_m: f64,
}

impl RoadBehind {
    /// Keeps `span_m` metres at a `dx_m` grid (e.g. 20 m at 0.05 m).
    pub fn new(dx_m: f64, span_m: f64) -> Result<RoadBehind> {
        if !(dx_m.is_finite() && dx_m > 0.0 && span_m.is_finite() && span_m >= 2.0 * dx_m) {
            return Err(EstimatorError::OutOfRange {
                name: "preview grid",
                value: dx_m,
                expected: "a grid step > 0 and a span of at least two steps",
            });
        }
        let n = (span_m / dx_m).ceil() as usize + 1;
        if n > 10_000_000 {
            return Err(EstimatorError::OutOfRange {
                name: "preview span_m",
                value: span_m,
                expected: "at most 1e7 grid points",
            });
        }
        Ok(RoadBehind {
            grid: DistanceGrid::new(dx_m),
            ring: vec![0.0; n],
            first_m: f64::INFINITY,
        })
    }

    /// Adds the front wheel's road height `z_m` at odometer distance `x_m` (non-decreasing).
    /// A non-finite height or distance is skipped (the grid is bridged by interpolation from
    /// the next valid one). Allocation-free.
    pub fn push(&mut self, x_m: f64, z_m: f64) {
        if !(x_m.is_finite() && z_m.is_finite()) {
            return;
        }
        if self.grid.last().is_none() {
            self.first_m = x_m;
        }
        let ring = &mut self.ring;
        let len = ring.len() as u64;
        self.grid
            .push(x_m, z_m, |i, z| ring[(i % len) as usize] = z);
    }

    /// The road height at odometer distance `x_m`, when it lies in the stored span (and not
    /// before the first height pushed).
    pub fn at(&self, x_m: f64) -> Option<f64> {
        let next = self.grid.points();
        if !x_m.is_finite() || x_m < self.first_m || next == 0 {
            return None;
        }
        let pos = x_m / self.grid.dx_m();
        let i = pos.floor() as u64;
        let newest = next - 1;
        let oldest = next.saturating_sub(self.ring.len() as u64);
        if i < oldest || i > newest {
            return None;
        }
        let z = |k: u64| self.ring[(k % self.ring.len() as u64) as usize];
        if i == newest {
            return (pos - i as f64 <= 1e-9).then(|| z(i));
        }
        let f = pos - i as f64;
        Some(z(i) + f * (z(i + 1) - z(i)))
    }

    /// The farthest distance stored, m (`None` before the first estimate).
    pub fn reach_m(&self) -> Option<f64> {
        let next = self.grid.points();
        (next > 0).then(|| (next - 1) as f64 * self.grid.dx_m())
    }
}

/// The class evidence of one corner on the road-position axis (front-axle odometer): for a
/// front wheel its odometer, for a rear wheel its odometer minus the wheelbase. Kept whole by
/// default, for fusing a recorded drive after the fact (offline: a rear wheel confirms a
/// position a wheelbase after the front, so a position's fused class is complete only then);
/// [`CornerEvidence::bounded`] keeps only the last metres, for a live service.
#[derive(Debug, Clone)]
pub struct CornerEvidence {
    /// (road position m, class coordinate), positions non-decreasing.
    points: VecDeque<(f64, f64)>,
    /// Points further than this behind the newest are dropped, m.
    span_m: f64,
    /// At most this many points are kept (the oldest go first).
    capacity: usize,
}

impl Default for CornerEvidence {
    fn default() -> Self {
        CornerEvidence {
            points: VecDeque::new(),
            span_m: f64::INFINITY,
            capacity: usize::MAX,
        }
    }
}

impl CornerEvidence {
    /// Evidence of the last `span_m` metres, at most `capacity` points, allocated once: pushing
    /// never allocates.
    pub fn bounded(span_m: f64, capacity: usize) -> CornerEvidence {
        let capacity = capacity.max(1);
        CornerEvidence {
            points: VecDeque::with_capacity(capacity),
            span_m,
            capacity,
        }
    }

    /// Adds the corner's Gd(n0) estimate at road position `x_m` (skipped when unknown).
    pub fn push(&mut self, x_m: f64, gd_n0_m3: f64) {
        if x_m.is_finite() && gd_n0_m3.is_finite() && gd_n0_m3 > 0.0 {
            while let Some(front) = self.points.front() {
                if self.points.len() >= self.capacity || front.0 < x_m - self.span_m {
                    self.points.pop_front();
                } else {
                    break;
                }
            }
            self.points
                .push_back((x_m, crate::iso8608::class_coordinate(gd_n0_m3)));
        }
    }

    /// Forgets everything (a new drive).
    pub fn clear(&mut self) {
        self.points.clear();
    }

    /// The farthest road position with evidence.
    pub fn reach_m(&self) -> Option<f64> {
        self.points.back().map(|p| p.0)
    }

    /// The class coordinate nearest road position `x_m`, within `tol_m`.
    fn at(&self, x_m: f64, tol_m: f64) -> Option<f64> {
        let i = self.points.partition_point(|p| p.0 < x_m);
        [i.checked_sub(1), Some(i)]
            .into_iter()
            .flatten()
            .filter_map(|k| self.points.get(k))
            .filter(|p| (p.0 - x_m).abs() <= tol_m)
            .min_by(|a, b| (a.0 - x_m).abs().total_cmp(&(b.0 - x_m).abs()))
            .map(|p| p.1)
    }
}

/// The mean class coordinate (log Gd(n0), see `iso8608::class_coordinate`) at road position
/// `x_m` of the corners that have an estimate within `tol_m` of it, and which of them did (bit
/// `i` for `corners[i]`); `None` when none has.
pub fn fused_coordinate(corners: &[CornerEvidence], x_m: f64, tol_m: f64) -> Option<(f64, u32)> {
    let (sum, n, mask) = corners
        .iter()
        .enumerate()
        .filter_map(|(i, c)| c.at(x_m, tol_m).map(|v| (i, v)))
        .fold((0.0, 0usize, 0u32), |(s, n, m), (i, v)| {
            (s + v, n + 1, m | (1u32 << i.min(31)))
        });
    (n > 0).then(|| (sum / n as f64, mask))
}

/// The class of a (fused) class coordinate: the nearest class, A…H.
pub fn class_of_coordinate(k: f64) -> Option<crate::IsoClass> {
    crate::IsoClass::from_index(k.round().clamp(0.0, 7.0) as usize)
}

/// The vehicle's class at road position `x_m`: the mean class coordinate (log Gd(n0)) of the
/// corners that have an estimate within `tol_m` of it, i.e. both tracks and both axles; `None`
/// when none has.
pub fn fused_class(corners: &[CornerEvidence], x_m: f64, tol_m: f64) -> Option<crate::IsoClass> {
    fused_coordinate(corners, x_m, tol_m).and_then(|(k, _)| class_of_coordinate(k))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_road_comes_back_at_its_distance_at_any_speed() {
        let road = |x: f64| 0.01 * (x / 3.0).sin() + 0.002 * (x * 1.7).cos();
        let mut behind = RoadBehind::new(0.05, 30.0).unwrap();
        // Speed from 2 to 30 m/s and a stop, 200 Hz.
        let (mut x, mut t) = (0.0, 0.0);
        while t < 20.0 {
            let v = if (8.0..10.0).contains(&t) {
                0.0
            } else {
                2.0 + 1.4 * t
            };
            behind.push(x, road(x));
            x += v * 0.005;
            t += 0.005;
        }
        let reach = behind.reach_m().unwrap();
        for back in [0.5, 2.7, 10.0, 29.0] {
            let xq = reach - back;
            let z = behind.at(xq).unwrap();
            // Linear interpolation of a smooth road sampled every ≤ 15 cm then gridded at 5 cm.
            assert!((z - road(xq)).abs() < 2e-4, "{back}: {z} vs {}", road(xq));
        }
        assert!(behind.at(reach - 31.0).is_none(), "older than the span");
        assert!(behind.at(reach + 0.2).is_none(), "not driven yet");
        // Nothing before the first estimate.
        let mut late = RoadBehind::new(0.05, 30.0).unwrap();
        late.push(3.0, 0.01);
        late.push(3.2, 0.02);
        assert!(late.at(2.9).is_none());
        assert!((late.at(3.1).unwrap() - 0.015).abs() < 1e-12);
    }

    #[test]
    fn the_vehicle_class_is_the_mean_of_the_corners_at_a_position() {
        use crate::IsoClass;
        let mut c = [CornerEvidence::default(), CornerEvidence::default()];
        for k in 0..100 {
            let x = k as f64 * 0.1;
            // One corner reads C, the other a little above D's lower half: mean C/D -> D.
            c[0].push(x, IsoClass::C.gd_geometric_mean_m3());
            c[1].push(x, IsoClass::D.gd_geometric_mean_m3() * 1.5);
        }
        assert_eq!(fused_class(&c, 5.0, 0.5), Some(IsoClass::D));
        assert_eq!(fused_class(&c[..1], 5.0, 0.5), Some(IsoClass::C));
        assert_eq!(fused_class(&c, 50.0, 0.5), None);
        let (k, mask) = fused_coordinate(&c, 5.0, 0.5).unwrap();
        assert_eq!(mask, 0b11);
        assert!((k - (2.0 + 3.0 + 1.5f64.ln() / 4f64.ln()) / 2.0).abs() < 1e-9);
    }

    #[test]
    fn bounded_evidence_keeps_the_last_metres_only() {
        let mut e = CornerEvidence::bounded(5.0, 1000);
        for k in 0..200 {
            e.push(k as f64 * 0.1, 2.56e-4);
        }
        assert!((e.reach_m().unwrap() - 19.9).abs() < 1e-9);
        assert!(e.at(10.0, 0.2).is_none(), "older than the span");
        assert!(e.at(19.0, 0.2).is_some());
        let mut small = CornerEvidence::bounded(100.0, 3);
        for k in 0..10 {
            small.push(k as f64, 2.56e-4);
        }
        assert!(small.at(6.0, 0.1).is_none() && small.at(7.0, 0.1).is_some());
    }

    #[test]
    fn bad_values_are_skipped_and_bad_grids_refused() {
        let mut b = RoadBehind::new(0.1, 5.0).unwrap();
        b.push(0.0, 0.0);
        b.push(0.5, f64::NAN);
        b.push(1.0, 1.0);
        assert!((b.at(0.5).unwrap() - 0.5).abs() < 1e-12);
        assert!(RoadBehind::new(0.0, 5.0).is_err());
        assert!(RoadBehind::new(0.1, 0.1).is_err());
    }
}
