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
    /// Heights by grid index modulo the ring's length, a power of two (so that a lookup masks
    /// the index instead of dividing it).
    ring: Vec<f64>,
    /// How many of the newest grid points are kept: the span's, at most the ring's length.
    kept: u64,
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
            ring: vec![0.0; n.next_power_of_two()],
            kept: n as u64,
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
        let mask = ring.len() as u64 - 1;
        self.grid
            .push(x_m, z_m, |i, z| ring[(i & mask) as usize] = z);
    }

    /// The road height at odometer distance `x_m`, when it lies in the stored span (and not
    /// before the first height pushed).
    pub fn at(&self, x_m: f64) -> Option<f64> {
        let next = self.grid.points();
        if !x_m.is_finite() || x_m < self.first_m || next == 0 {
            return None;
        }
        let pos = x_m / self.grid.dx_m();
        if pos < 0.0 {
            // The grid starts at 0 m.
            return None;
        }
        // Truncation is the floor of a non-negative value, without a call into libm.
        let i = pos as u64;
        let newest = next - 1;
        let oldest = next.saturating_sub(self.kept);
        if i < oldest || i > newest {
            return None;
        }
        let mask = self.ring.len() as u64 - 1;
        let z = |k: u64| self.ring[(k & mask) as usize];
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
    /// The points, positions non-decreasing.
    points: VecDeque<EvidencePoint>,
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

/// One corner's class evidence at a road position.
#[derive(Debug, Clone, Copy)]
struct EvidencePoint {
    /// Road position, m.
    x_m: f64,
    /// Class coordinate.
    k: f64,
    /// Where the run of points of this class that it ends began, m: kept so that the fusion's
    /// "since when" is a lookup, not a walk back over the points.
    run_start_m: f64,
    /// The class index `k` rounds to, kept so that the fusion's scans compare integers.
    class: u8,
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
                if self.points.len() >= self.capacity || front.x_m < x_m - self.span_m {
                    self.points.pop_front();
                } else {
                    break;
                }
            }
            let k = crate::iso8608::class_coordinate(gd_n0_m3);
            let class = class_index(k) as u8;
            let run_start_m = match self.points.back() {
                Some(last) if last.class == class => last.run_start_m,
                _ => x_m,
            };
            self.points.push_back(EvidencePoint {
                x_m,
                k,
                run_start_m,
                class,
            });
        }
    }

    /// Forgets everything (a new drive).
    pub fn clear(&mut self) {
        self.points.clear();
    }

    /// The farthest road position with evidence.
    pub fn reach_m(&self) -> Option<f64> {
        self.points.back().map(|p| p.x_m)
    }

    /// The index of the point nearest road position `x_m`, within `tol_m`.
    fn nearest(&self, x_m: f64, tol_m: f64) -> Option<usize> {
        let i = self.points.partition_point(|p| p.x_m < x_m);
        [i.checked_sub(1), Some(i)]
            .into_iter()
            .flatten()
            .filter_map(|k| self.points.get(k).map(|p| (k, (p.x_m - x_m).abs())))
            .filter(|(_, d)| *d <= tol_m)
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(k, _)| k)
    }

    /// The class coordinate nearest road position `x_m`, within `tol_m`.
    #[cfg(test)]
    fn at(&self, x_m: f64, tol_m: f64) -> Option<f64> {
        self.nearest(x_m, tol_m)
            .and_then(|k| self.points.get(k))
            .map(|p| p.k)
    }

    /// What this corner says at `x_m`: its class coordinate there (within `tol_m`), where that
    /// class began (within `lookback_m` behind), and, when its class changes within the next
    /// `lead_m` metres, where and with which coordinate the new class begins.
    fn reading(&self, x_m: f64, tol_m: f64, lead_m: f64, lookback_m: f64) -> Option<Reading> {
        let i = self.nearest(x_m, tol_m)?;
        let here = *self.points.get(i)?;
        let (now, run_start) = (here.k, here.run_start_m);
        let next = self
            .points
            .range(i + 1..)
            .take_while(|p| p.x_m <= x_m + lead_m)
            .find(|p| p.class != here.class)
            .map(|p| (p.x_m, p.k));
        // The run's start, or the oldest point kept when the run began before it.
        let oldest = self.points.front().map_or(run_start, |p| p.x_m);
        let start = run_start.max(oldest);
        let since = if start >= x_m - lookback_m {
            start
        } else {
            f64::NEG_INFINITY
        };
        Some(Reading { now, since, next })
    }
}

/// One corner's evidence at a position (see [`CornerEvidence::reading`]).
#[derive(Debug, Clone, Copy)]
struct Reading {
    /// Class coordinate at the position.
    now: f64,
    /// Where the corner's class at the position began, m; −∞ when further back than the
    /// look-back.
    since: f64,
    /// (position, coordinate) where the next class begins, when the corner changes class
    /// shortly after.
    next: Option<(f64, f64)>,
}

/// The class index 0 (A) … 7 (H) a class coordinate rounds to.
fn class_index(k: f64) -> usize {
    k.round().clamp(0.0, 7.0) as usize
}

/// How far beyond a position the corners' evidence is read for a class change there, m
/// (see [`fuse`]). A corner's detection delay at a class change is 1.5–3 m on average and up to
/// ~15 m (`vehicle_fusion_eval`); a corner that changes within this distance to a class another
/// corner already reports is taken to be late. The vehicle's class at a position is final once
/// every corner's evidence reaches this far beyond it.
pub const FUSE_LEAD_M: f64 = 6.0;

/// How far behind a position a corner's change of class still counts as recent, m (the tie
/// rule of [`fuse`]). Evidence this far behind must still be held (a bounded
/// [`CornerEvidence`] keeps at least this much behind the position it is asked about).
pub const FUSE_LOOKBACK_M: f64 = 15.0;

/// The vehicle's class at a road position, fused from its corners.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fused {
    /// The fused class.
    pub class: crate::IsoClass,
    /// The mean class coordinate (log4 Gd(n0) scale, see `iso8608::class_coordinate`) of the
    /// corners that voted for `class`; it rounds to `class`.
    pub coordinate: f64,
    /// Which corners had evidence at the position (bit `i` for `corners[i]`).
    pub corners: u32,
}

/// The vehicle's class at road position `x_m` from the corners' evidence within `tol_m` of it,
/// reading `lead_m` beyond it for late corners (use [`FUSE_LEAD_M`]; 0 = each corner's class
/// where it is); `None` when no corner has evidence there.
///
/// Why not the mean of the corners' coordinates: a corner's errors are not noise around the
/// truth but a delay at a class change (its change detector needs a few metres of the new road)
/// and the odd corner far off; a mean spreads every corner's delay over the fused value and
/// follows an outlier. So:
///
/// 1. Each corner votes for its class at `x_m`, except a late one: a corner whose class changes
///    within `lead_m` after `x_m` to a class that another corner already reports at `x_m` votes
///    for that new class (the other corner has seen the change; this one will).
/// 2. The vehicle's class is the median of the votes: one corner wrong while three agree is
///    outvoted.
/// 3. A tie (two against two) goes to the class a corner changed to most recently (within
///    [`FUSE_LOOKBACK_M`]): corners are late at a change far more often than early (on the
///    simulated tours 1.5–3 m late against 0.0–0.5 m early on average), so the pair that has
///    changed has seen something the other pair has not yet. Without a recent change it goes to
///    the smoother class, since a corner's block that straddles a change carries the rougher
///    road's energy (the rough class spreads into the smooth one).
///
/// Deterministic and allocation-free (two passes over the corners, at most 8 classes).
pub fn fuse(corners: &[CornerEvidence], x_m: f64, tol_m: f64, lead_m: f64) -> Option<Fused> {
    // What the corners report at the position, by class.
    let mut now = [0u32; 8];
    for c in corners {
        if let Some(r) = c.nearest(x_m, tol_m).and_then(|i| c.points.get(i)) {
            now[usize::from(r.class)] += 1;
        }
    }
    let mut votes = [0u32; 8];
    let mut sums = [0.0f64; 8];
    // Per class, the latest position where one of its voters changed to it.
    let mut newest = [f64::NEG_INFINITY; 8];
    let mut mask = 0u32;
    for (i, c) in corners.iter().enumerate() {
        let Some(r) = c.reading(x_m, tol_m, lead_m, FUSE_LOOKBACK_M) else {
            continue;
        };
        let (k, since) = match r.next {
            Some((at, next)) if now[class_index(next)] > 0 => (next, at),
            _ => (r.now, r.since),
        };
        let class = class_index(k);
        votes[class] += 1;
        sums[class] += k;
        newest[class] = newest[class].max(since);
        mask |= 1u32 << i.min(31);
    }
    let n: u32 = votes.iter().sum();
    if n == 0 {
        return None;
    }
    // Lower median: the class holding vote number ⌈n/2⌉ in class order.
    let mut seen = 0;
    let lower = votes.iter().position(|v| {
        seen += v;
        2 * seen >= n
    })?;
    // A tie: exactly half the votes at or below `lower`, the rest from `upper` up.
    let upper = (lower + 1..8).find(|k| votes[*k] > 0);
    let class = match upper {
        Some(upper) if 2 * seen == n && newest[upper] > newest[lower] => upper,
        _ => lower,
    };
    Some(Fused {
        class: crate::IsoClass::from_index(class)?,
        coordinate: sums[class] / f64::from(votes[class]),
        corners: mask,
    })
}

/// The fused class coordinate at road position `x_m` ([`fuse`] with [`FUSE_LEAD_M`]) and which
/// corners had evidence there (bit `i` for `corners[i]`); `None` when none has.
pub fn fused_coordinate(corners: &[CornerEvidence], x_m: f64, tol_m: f64) -> Option<(f64, u32)> {
    fuse(corners, x_m, tol_m, FUSE_LEAD_M).map(|f| (f.coordinate, f.corners))
}

/// The class of a (fused) class coordinate: the nearest class, A…H.
pub fn class_of_coordinate(k: f64) -> Option<crate::IsoClass> {
    crate::IsoClass::from_index(class_index(k))
}

/// The vehicle's class at road position `x_m` ([`fuse`] with [`FUSE_LEAD_M`]): both tracks
/// and both axles; `None` when no corner has an estimate within `tol_m` of it.
pub fn fused_class(corners: &[CornerEvidence], x_m: f64, tol_m: f64) -> Option<crate::IsoClass> {
    fuse(corners, x_m, tol_m, FUSE_LEAD_M).map(|f| f.class)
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

    /// Four corners on 0..100 m at 0.1 m, corner `i` reporting `gd(i, x)`.
    fn corners(gd: impl Fn(usize, f64) -> f64) -> [CornerEvidence; 4] {
        let mut c: [CornerEvidence; 4] = Default::default();
        for k in 0..1000 {
            let x = k as f64 * 0.1;
            for (i, e) in c.iter_mut().enumerate() {
                e.push(x, gd(i, x));
            }
        }
        c
    }

    #[test]
    fn one_corner_wrong_while_three_agree_is_outvoted() {
        use crate::IsoClass;
        // Three read C, one E: the mean coordinate (2 + 2 + 2 + 4) / 4 = 2.5 would say D.
        let c = corners(|i, _| {
            if i == 2 {
                IsoClass::E.gd_geometric_mean_m3()
            } else {
                IsoClass::C.gd_geometric_mean_m3()
            }
        });
        assert_eq!(fused_class(&c, 50.0, 0.5), Some(IsoClass::C));
        let f = fuse(&c, 50.0, 0.5, FUSE_LEAD_M).unwrap();
        assert_eq!(f.corners, 0b1111);
        assert!((f.coordinate - 2.0).abs() < 1e-9, "{f:?}");
        assert_eq!(class_of_coordinate(f.coordinate), Some(f.class));
        assert_eq!(fused_class(&c, 150.0, 0.5), None);
        assert_eq!(fused_class(&c[..1], 50.0, 0.5), Some(IsoClass::C));
    }

    #[test]
    fn a_tie_goes_to_the_smoother_class_and_the_coordinate_is_its_voters_mean() {
        use crate::IsoClass;
        // Two read C, two a little above D's lower half: the mean would round to D.
        let c = corners(|i, _| {
            if i < 2 {
                IsoClass::C.gd_geometric_mean_m3()
            } else {
                IsoClass::D.gd_geometric_mean_m3() * 1.5
            }
        });
        let (k, mask) = fused_coordinate(&c, 5.0, 0.5).unwrap();
        assert_eq!(mask, 0b1111);
        assert!((k - 2.0).abs() < 1e-9, "{k}");
        assert_eq!(fused_class(&c, 5.0, 0.5), Some(IsoClass::C));
        // Three of D: D, its coordinate theirs.
        let d = corners(|i, _| {
            if i == 0 {
                IsoClass::C.gd_geometric_mean_m3()
            } else {
                IsoClass::D.gd_geometric_mean_m3() * 1.5
            }
        });
        let f = fuse(&d, 5.0, 0.5, FUSE_LEAD_M).unwrap();
        assert_eq!(f.class, IsoClass::D);
        assert!((f.coordinate - (3.0 + 1.5f64.ln() / 4f64.ln())).abs() < 1e-9);
    }

    #[test]
    fn at_a_class_change_the_vehicle_switches_with_the_first_corner_not_before() {
        use crate::IsoClass;
        // B up to 50 m, then D; corner 0 sees it at once, the others 3, 4 and 5 m late.
        let late = [0.0, 3.0, 4.0, 5.0];
        let c = corners(|i, x| {
            if x >= 50.0 + late[i] {
                IsoClass::D.gd_geometric_mean_m3()
            } else {
                IsoClass::B.gd_geometric_mean_m3()
            }
        });
        for k in 0..200 {
            let x = 30.0 + k as f64 * 0.1;
            let want = if x >= 50.0 { IsoClass::D } else { IsoClass::B };
            assert_eq!(fused_class(&c, x, 0.05), Some(want), "x {x}");
        }
        // Without reading ahead the three late corners hold the vehicle back.
        assert_eq!(
            fuse(&c, 51.0, 0.05, 0.0).map(|f| f.class),
            Some(IsoClass::B)
        );
        // The same on the way down (D to B), where the late corners are rough for longer.
        let down = corners(|i, x| {
            if x >= 50.0 + late[i] {
                IsoClass::B.gd_geometric_mean_m3()
            } else {
                IsoClass::D.gd_geometric_mean_m3()
            }
        });
        for k in 0..200 {
            let x = 30.0 + k as f64 * 0.1;
            let want = if x >= 50.0 { IsoClass::B } else { IsoClass::D };
            assert_eq!(fused_class(&down, x, 0.05), Some(want), "x {x}");
        }
    }

    #[test]
    fn a_tie_goes_to_the_pair_that_changed() {
        use crate::IsoClass;
        // B up to 50 m, then D; two corners see it at once, two 10 m late (beyond the lead):
        // from 50 to 54 m it is two against two, and the pair that changed is right.
        let late = [0.0, 10.0, 0.0, 10.0];
        let c = corners(|i, x| {
            if x >= 50.0 + late[i] {
                IsoClass::D.gd_geometric_mean_m3()
            } else {
                IsoClass::B.gd_geometric_mean_m3()
            }
        });
        for k in 0..300 {
            let x = 30.0 + k as f64 * 0.1;
            let want = if x >= 50.0 { IsoClass::D } else { IsoClass::B };
            assert_eq!(fused_class(&c, x, 0.05), Some(want), "x {x}");
        }
        // A change longer ago than the look-back is no longer news: the smoother class.
        let old = corners(|i, x| {
            if i < 2 && x >= 20.0 {
                IsoClass::D.gd_geometric_mean_m3()
            } else {
                IsoClass::B.gd_geometric_mean_m3()
            }
        });
        assert_eq!(fused_class(&old, 30.0, 0.05), Some(IsoClass::D));
        assert_eq!(
            fused_class(&old, 20.0 + FUSE_LOOKBACK_M + 1.0, 0.05),
            Some(IsoClass::B)
        );
    }

    #[test]
    fn a_short_excursion_of_one_corner_is_not_followed() {
        use crate::IsoClass;
        // Corner 1 reads E for 2 m in a stretch of C: the others do not change, so nothing
        // makes them late, and the excursion is outvoted all along.
        let c = corners(|i, x| {
            if i == 1 && (40.0..42.0).contains(&x) {
                IsoClass::E.gd_geometric_mean_m3()
            } else {
                IsoClass::C.gd_geometric_mean_m3()
            }
        });
        for k in 0..200 {
            let x = 30.0 + k as f64 * 0.1;
            assert_eq!(fused_class(&c, x, 0.05), Some(IsoClass::C), "x {x}");
        }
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
