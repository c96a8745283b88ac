//! Road segments: the per-sample estimates of one corner summarised per stretch of road of a
//! fixed length (100 m by default) on the distance axis — what a map or a road agency uses.
//!
//! Distance is the corner's odometer (trapezoidal integral of its speed over its time), so it
//! is correct at any speed and stands still at a stop. Per segment:
//! - the class: the per-sample class reported over most of the segment's length (each sample
//!   weighs the distance driven up to it, so a stop or a slow pass does not outvote the rest of
//!   the segment; ties go to the rougher class);
//! - Gd(n0): the geometric mean over the length of the samples that have one (the mean of its
//!   class coordinate), the summary of the road covered; a segment across a change of road reads
//!   between the two, where a median would read one of them;
//! - waviness: the median over the length of the samples that have one (a weighted histogram,
//!   so the per-sample path never allocates);
//! - the IRI of the estimated road: the road resampled on a 0.1 m grid along the odometer and
//!   run through the Golden Car ([`crate::iri::IriMeter`], 11 m lead-in at the start of the
//!   drive; its state runs on across segments). Invalid road samples hold the last valid
//!   height; a segment with more than [`MAX_INVALID_FRACTION`] of them gets no IRI;
//! - the short events (potholes, bumps, joints) reported in it.
//!
//! A segment is complete when the odometer passes its end and the IRI meter has closed it
//! (0.15 m later, the centre of its slope base); the last, partial segment comes out at
//! [`Segmenter::finish`] when it covers at least half a segment (the IRI's own rule), so a
//! drive of 250 m gives segments 0–100, 100–200 and 200–250.

use std::collections::VecDeque;

use crate::dsp::DistanceGrid;
use crate::iri::{IriMeter, IriSegment};
use crate::iso8608::{IsoClass, class_coordinate, gd_at_class_coordinate};
use crate::pipeline::Estimate;
use crate::{EstimatorError, Result};

/// Grid step of the road resampled for the IRI, m.
pub const IRI_GRID_M: f64 = 0.1;
/// A segment whose road estimate is invalid on more than this fraction of its samples gets no
/// IRI.
pub const MAX_INVALID_FRACTION: f64 = 0.1;

/// Bins of the waviness histogram: 0.5 … 4.5 in steps of 0.01.
const W_BINS: usize = 400;
const W_LO: f64 = 0.5;
const W_STEP: f64 = 0.01;

/// One road segment of one corner.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoadSegment {
    /// Index of the segment along the drive (0 = the first `length_m`).
    pub index: u64,
    /// Start along the corner's odometer, m.
    pub start_m: f64,
    /// End, m (the last distance driven for a partial last segment).
    pub end_m: f64,
    /// Time the corner entered the segment, s.
    pub t_start_s: f64,
    /// Time of its last sample in the segment, s.
    pub t_end_s: f64,
    /// The class reported over most of the segment's length; `None` when no moving sample had
    /// one.
    pub class: Option<IsoClass>,
    /// Geometric mean of Gd(n0) over the length of the samples that have one, m³; NaN when none
    /// did.
    pub gd_n0_m3: f64,
    /// Median waviness over the length of the samples that have one; NaN when none did.
    pub waviness: f64,
    /// IRI of the estimated road over the segment, m/km; NaN when it cannot be given (the
    /// 11 m lead-in, or too many invalid road samples).
    pub iri_m_per_km: f64,
    /// Short events reported in the segment.
    pub events: u32,
    /// Samples in the segment.
    pub samples: u64,
}

/// The odometer of one corner: distance as the trapezoidal integral of speed over time.
#[derive(Debug, Clone, Copy, Default)]
pub struct Odometer {
    last: Option<(f64, f64)>,
    distance_m: f64,
}

impl Odometer {
    /// Distance after the sample at `t_s` with speed `v_mps` (the first sample is at 0 m): the
    /// trapezoid from the last sample with a speed. A sample whose speed or time is not finite
    /// is skipped, so a gap of missing speeds is bridged from the valid samples on either side
    /// of it; a negative speed counts as standing still; time that does not advance adds
    /// nothing (and the integral goes on from that sample, so a clock that restarts does not
    /// stall the odometer).
    pub fn advance(&mut self, t_s: f64, v_mps: f64) -> f64 {
        if !(v_mps.is_finite() && t_s.is_finite()) {
            return self.distance_m;
        }
        let v = v_mps.max(0.0);
        if let Some((t0, v0)) = self.last
            && t_s > t0
        {
            self.distance_m += 0.5 * (v0 + v) * (t_s - t0);
        }
        self.last = Some((t_s, v));
        self.distance_m
    }

    /// Distance so far, m.
    pub fn distance_m(&self) -> f64 {
        self.distance_m
    }
}

/// Position fixes along the odometer (GNSS at its own rate), for the position of any
/// distance: linear between the two fixes around it, the nearest fix beyond the first or the
/// last (a car does not leave its road between two fixes; it is not extrapolated off it).
///
/// Offline a track holds a whole drive ([`Track::new`]); live it is a window of the latest
/// fixes ([`Track::bounded`], [`Track::push`]) that never allocates once made.
#[derive(Debug, Clone, Default)]
pub struct Track {
    /// (distance, lat_deg, lon_deg), distance non-decreasing.
    fixes: VecDeque<(f64, f64, f64)>,
    /// Most fixes kept (`push` drops the oldest beyond it); `None` = unbounded.
    capacity: Option<usize>,
}

impl Track {
    /// A track from fixes at odometer distances (in drive order).
    pub fn new(fixes: Vec<(f64, f64, f64)>) -> Track {
        Track {
            fixes: fixes.into(),
            capacity: None,
        }
    }

    /// An empty track that keeps the latest `capacity` fixes (at least one).
    pub fn bounded(capacity: usize) -> Track {
        let capacity = capacity.max(1);
        Track {
            fixes: VecDeque::with_capacity(capacity),
            capacity: Some(capacity),
        }
    }

    /// Appends the fix at `distance_m`. A fix behind the last one (the odometer never goes
    /// back) is placed at the last one's distance, so the track stays ordered.
    pub fn push(&mut self, distance_m: f64, lat_deg: f64, lon_deg: f64) {
        if !(distance_m.is_finite() && lat_deg.is_finite() && lon_deg.is_finite()) {
            return;
        }
        let x = self
            .fixes
            .back()
            .map_or(distance_m, |b| distance_m.max(b.0));
        if self.capacity.is_some_and(|c| self.fixes.len() >= c) {
            self.fixes.pop_front();
        }
        self.fixes.push_back((x, lat_deg, lon_deg));
    }

    /// Forgets every fix (a new drive).
    pub fn clear(&mut self) {
        self.fixes.clear();
    }

    /// True without any fix.
    pub fn is_empty(&self) -> bool {
        self.fixes.is_empty()
    }

    /// (lat_deg, lon_deg) at `distance_m`; `None` without fixes.
    pub fn at(&self, distance_m: f64) -> Option<(f64, f64)> {
        let first = self.fixes.front()?;
        let last = self.fixes.back()?;
        if distance_m <= first.0 {
            return Some((first.1, first.2));
        }
        if distance_m >= last.0 {
            return Some((last.1, last.2));
        }
        let i = self.fixes.partition_point(|f| f.0 <= distance_m);
        let (a, b) = (self.fixes[i - 1], self.fixes[i]);
        let f = if b.0 > a.0 {
            (distance_m - a.0) / (b.0 - a.0)
        } else {
            0.0
        };
        Some((a.1 + f * (b.1 - a.1), a.2 + f * (b.2 - a.2)))
    }
}

/// A weighted histogram on a fixed grid, for medians without storing the values.
#[derive(Debug, Clone)]
struct Histogram {
    weights: Vec<f64>,
    lo: f64,
    step: f64,
    total: f64,
}

impl Histogram {
    fn new(bins: usize, lo: f64, step: f64) -> Histogram {
        Histogram {
            weights: vec![0.0; bins],
            lo,
            step,
            total: 0.0,
        }
    }

    /// Adds `x` with `weight` (> 0; others are ignored).
    fn add(&mut self, x: f64, weight: f64) {
        if !(x.is_finite() && weight.is_finite() && weight > 0.0) {
            return;
        }
        let last = self.weights.len() - 1;
        let i = ((x - self.lo) / self.step).floor().clamp(0.0, last as f64) as usize;
        self.weights[i] += weight;
        self.total += weight;
    }

    /// Weighted median (centre of the bin holding it); NaN when empty.
    fn median(&self) -> f64 {
        if self.total <= 0.0 {
            return f64::NAN;
        }
        let half = 0.5 * self.total;
        let mut seen = 0.0;
        for (i, w) in self.weights.iter().enumerate() {
            seen += w;
            if seen >= half {
                return self.lo + (i as f64 + 0.5) * self.step;
            }
        }
        // Rounding left the running sum a hair under half: the last bin with weight.
        self.weights
            .iter()
            .rposition(|w| *w > 0.0)
            .map_or(f64::NAN, |i| self.lo + (i as f64 + 0.5) * self.step)
    }

    fn clear(&mut self) {
        self.weights.fill(0.0);
        self.total = 0.0;
    }
}

/// What is gathered over one segment.
#[derive(Debug, Clone)]
struct Tally {
    index: u64,
    t_start_s: f64,
    t_end_s: f64,
    end_m: f64,
    /// Length over which each class was reported, m.
    classes: [f64; 8],
    /// Σ step × class coordinate of Gd(n0), and Σ step, over the samples that have one.
    gd_coordinate_sum: f64,
    gd_length_m: f64,
    waviness: Histogram,
    events: u32,
    samples: u64,
    invalid: u64,
}

impl Tally {
    fn new() -> Tally {
        Tally {
            index: 0,
            t_start_s: f64::NAN,
            t_end_s: f64::NAN,
            end_m: 0.0,
            classes: [0.0; 8],
            gd_coordinate_sum: 0.0,
            gd_length_m: 0.0,
            waviness: Histogram::new(W_BINS, W_LO, W_STEP),
            events: 0,
            samples: 0,
            invalid: 0,
        }
    }

    fn restart(&mut self, index: u64) {
        self.index = index;
        self.t_start_s = f64::NAN;
        self.t_end_s = f64::NAN;
        self.classes = [0.0; 8];
        self.gd_coordinate_sum = 0.0;
        self.gd_length_m = 0.0;
        self.waviness.clear();
        self.events = 0;
        self.samples = 0;
        self.invalid = 0;
    }

    /// Adds the sample at odometer `distance_m`, which covers the `step_m` driven since the one
    /// before it.
    fn add(&mut self, e: &Estimate, distance_m: f64, step_m: f64) {
        if self.samples == 0 {
            self.t_start_s = e.t_s;
        }
        self.t_end_s = e.t_s;
        self.end_m = distance_m;
        self.samples += 1;
        let r = &e.roughness;
        if let Some(c) = r.class {
            self.classes[c.index()] += step_m;
        }
        if r.gd_n0_m3.is_finite() && r.gd_n0_m3 > 0.0 && step_m > 0.0 {
            self.gd_coordinate_sum += step_m * class_coordinate(r.gd_n0_m3);
            self.gd_length_m += step_m;
        }
        if r.waviness.is_finite() && r.waviness > 0.0 {
            self.waviness.add(r.waviness, step_m);
        }
        if r.event.is_some() {
            self.events += 1;
        }
        if !(e.road.valid && e.road.z_r_hat_m.is_finite()) {
            self.invalid += 1;
        }
    }

    /// The summary of a segment the odometer has left (it ends at its boundary).
    fn summary(&self, length_m: f64, iri: Option<&IriSegment>) -> RoadSegment {
        self.summary_to(length_m, (self.index + 1) as f64 * length_m, iri)
    }

    /// The summary of a segment ending at `end_m`.
    fn summary_to(&self, length_m: f64, end_m: f64, iri: Option<&IriSegment>) -> RoadSegment {
        // The class over most of the length; the rougher one on a tie (`max_by` keeps the last
        // of equals, and the classes run from A up).
        let class = (0..8)
            .max_by(|&a, &b| self.classes[a].total_cmp(&self.classes[b]))
            .filter(|&i| self.classes[i] > 0.0)
            .and_then(IsoClass::from_index);
        let gd_coordinate = if self.gd_length_m > 0.0 {
            self.gd_coordinate_sum / self.gd_length_m
        } else {
            f64::NAN
        };
        let trusted = (self.invalid as f64) <= MAX_INVALID_FRACTION * self.samples as f64;
        RoadSegment {
            index: self.index,
            start_m: self.index as f64 * length_m,
            end_m,
            t_start_s: self.t_start_s,
            t_end_s: self.t_end_s,
            class,
            gd_n0_m3: gd_at_class_coordinate(gd_coordinate),
            waviness: self.waviness.median(),
            iri_m_per_km: match iri {
                Some(s) if trusted => s.iri_m_per_km,
                _ => f64::NAN,
            },
            events: self.events,
            samples: self.samples,
        }
    }
}

/// Streaming segment summaries of one corner's estimates.
#[derive(Debug, Clone)]
pub struct Segmenter {
    length_m: f64,
    odometer: Odometer,
    current: Tally,
    /// The segment the odometer has left, waiting for its IRI when `closed_open` (the two
    /// tallies swap at a boundary, so no segment allocates).
    closed: Tally,
    closed_open: bool,
    meter: IriMeter,
    /// The road on the IRI grid; its last sample is the height an invalid estimate holds.
    grid: DistanceGrid,
}

impl Segmenter {
    /// A segmenter of `length_m` segments (≥ 10 m).
    pub fn new(length_m: f64) -> Result<Segmenter> {
        if !(length_m.is_finite() && (10.0..=1e6).contains(&length_m)) {
            return Err(EstimatorError::OutOfRange {
                name: "segment length_m",
                value: length_m,
                expected: "10 m to 1000 km",
            });
        }
        Ok(Segmenter {
            length_m,
            odometer: Odometer::default(),
            current: Tally::new(),
            closed: Tally::new(),
            closed_open: false,
            meter: IriMeter::new(IRI_GRID_M, 0.0, length_m)?,
            grid: DistanceGrid::new(IRI_GRID_M),
        })
    }

    /// Segment length, m.
    pub fn length_m(&self) -> f64 {
        self.length_m
    }

    /// Distance driven so far, m.
    pub fn distance_m(&self) -> f64 {
        self.odometer.distance_m()
    }

    /// Adds the next estimate of the corner (in time order); calls `out` for each segment it
    /// completes. Allocation-free.
    pub fn push(&mut self, e: &Estimate, out: &mut impl FnMut(RoadSegment)) {
        let before = self.odometer.distance_m();
        let x = self.odometer.advance(e.t_s, e.v_mps);
        let index = (x / self.length_m).floor() as u64;
        if index != self.current.index && self.current.samples > 0 {
            // The odometer has left the segment: it waits for the IRI meter to close it too.
            if self.closed_open {
                out(self.closed.summary(self.length_m, None));
            }
            std::mem::swap(&mut self.closed, &mut self.current);
            self.closed_open = true;
            self.current.restart(index);
        } else if self.current.samples == 0 {
            self.current.restart(index);
        }
        self.current.add(e, x, x - before);
        self.feed_iri(x, e, out);
    }

    /// The road height at this sample onto the IRI grid, up to distance `x`.
    fn feed_iri(&mut self, x: f64, e: &Estimate, out: &mut impl FnMut(RoadSegment)) {
        let valid = e.road.valid && e.road.z_r_hat_m.is_finite();
        let z = match (valid, self.grid.last()) {
            (true, _) => e.road.z_r_hat_m,
            (false, Some((_, held))) => held,
            (false, None) => return,
        };
        let (meter, closed, open) = (&mut self.meter, &self.closed, &mut self.closed_open);
        let length_m = self.length_m;
        self.grid.push(x, z, |_, zi| {
            // A finite height is never refused; the meter's segments close ours.
            let _ = meter.push(zi, &mut |seg: IriSegment| {
                if std::mem::take(open) {
                    out(closed.summary(length_m, Some(&seg)));
                }
            });
        });
    }

    /// Ends the drive: the segment still waiting for its IRI, then the partial last one when it
    /// covers at least half a segment.
    pub fn finish(&mut self, out: &mut impl FnMut(RoadSegment)) {
        let summary = self.meter.finish().ok();
        // A tally's IRI segment is the meter's last one when the drive ended just past it.
        let iri_of = |t: &Tally| {
            summary
                .as_ref()
                .and_then(|s| s.last_segment)
                .filter(|s| (s.start_m - t.index as f64 * self.length_m).abs() < 1e-6)
        };
        if std::mem::take(&mut self.closed_open) {
            out(self
                .closed
                .summary(self.length_m, iri_of(&self.closed).as_ref()));
        }
        let t = &self.current;
        let covered = t.end_m - t.index as f64 * self.length_m;
        if t.samples > 0 && covered >= 0.5 * self.length_m * (1.0 - 1e-9) {
            let end = t.end_m;
            out(t.summary_to(self.length_m, end, iri_of(t).as_ref()));
        }
        self.current.samples = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::{FeatureKind, RoadEvent, RoadOutput, Roughness};

    fn estimate(t: f64, v: f64, z: f64, class: IsoClass, gd: f64, event: bool) -> Estimate {
        Estimate {
            t_s: t,
            v_mps: v,
            road: RoadOutput {
                z_r_hat_m: z,
                valid: true,
            },
            roughness: Roughness {
                gd_n0_m3: gd,
                class: Some(class),
                waviness: 2.0,
                event: event.then_some(RoadEvent {
                    kind: FeatureKind::Pothole,
                    height_m: -0.03,
                    length_m: 0.5,
                    distance_m: 0.0,
                }),
                ..Roughness::default()
            },
            ..Estimate::default()
        }
    }

    fn run(n: usize, dt: f64, f: impl Fn(usize, f64) -> Estimate) -> Vec<RoadSegment> {
        let mut s = Segmenter::new(100.0).unwrap();
        let mut out = Vec::new();
        for k in 0..n {
            s.push(&f(k, k as f64 * dt), &mut |seg| out.push(seg));
        }
        s.finish(&mut |seg| out.push(seg));
        out
    }

    #[test]
    fn segments_follow_the_odometer_with_class_gd_and_events() {
        // 10 m/s for 25.1 s at 200 Hz: 251 m -> 0-100, 100-200, 200-251.
        let c = IsoClass::C;
        let segs = run(5021, 0.005, |k, t| {
            let class = if t < 10.0 { c } else { IsoClass::D };
            estimate(t, 10.0, 0.0, class, class.gd_geometric_mean_m3(), k == 3000)
        });
        assert_eq!(segs.len(), 3, "{segs:?}");
        assert_eq!(segs[0].start_m, 0.0);
        assert_eq!(segs[0].end_m, 100.0);
        assert_eq!(segs[0].class, Some(c));
        assert!((segs[0].gd_n0_m3 / c.gd_geometric_mean_m3() - 1.0).abs() < 0.03);
        assert!((segs[0].t_end_s - 10.0).abs() < 0.01, "{:?}", segs[0]);
        assert_eq!(segs[1].class, Some(IsoClass::D));
        assert_eq!(segs[1].events, 1);
        assert_eq!(segs[0].events + segs[2].events, 0);
        assert!((segs[2].end_m - 251.0).abs() < 1e-9, "{:?}", segs[2]);
        assert!((segs[1].waviness - 2.0).abs() < 0.01);
        // A flat road: IRI 0 once the lead-in has passed, in every segment.
        for s in &segs {
            assert!(s.iri_m_per_km.abs() < 1e-9, "{s:?}");
        }
    }

    #[test]
    fn iri_of_a_sine_road_matches_the_profile_meter() {
        // The same road given to the profile meter directly on its grid.
        let v = 20.0;
        let dt = 0.005;
        let n = 12001; // 1200 m
        let z = |x: f64| 0.004 * (2.0 * std::f64::consts::PI * x / 5.0).sin();
        let segs = run(n, dt, |_, t| {
            estimate(t, v, z(v * t), IsoClass::C, 2.5e-4, false)
        });
        let grid: Vec<f64> = (0..=12000).map(|i| z(i as f64 * IRI_GRID_M)).collect();
        let reference = crate::iri::iri_profile(&grid, IRI_GRID_M, 0.0, 100.0).unwrap();
        assert_eq!(segs.len(), 12);
        for (s, r) in segs.iter().zip(&reference.segments) {
            // Linear interpolation of 0.1 m road samples onto the 0.1 m grid: equal up to the
            // interpolation of a 5 m sine.
            assert!(
                (s.iri_m_per_km / r.iri_m_per_km - 1.0).abs() < 0.01,
                "{s:?} vs {r:?}"
            );
        }
    }

    #[test]
    fn a_stop_adds_no_distance_and_invalid_road_drops_the_iri() {
        let segs = run(6001, 0.01, |k, t| {
            // 10 m/s, a 10 s stop from 25 s (at 250 m), 10 m/s again.
            let v = if (2500..3500).contains(&k) { 0.0 } else { 10.0 };
            let mut e = estimate(t, v, 0.001, IsoClass::B, 6.4e-5, false);
            // The second 100 m: road invalid on a third of its samples.
            if (1000..1700).contains(&k) && k % 3 == 0 {
                e.road.valid = false;
            }
            e
        });
        // 50 s of which 10 standing: 500 m -> 5 segments.
        assert_eq!(segs.len(), 5, "{segs:?}");
        assert!(segs[1].iri_m_per_km.is_nan(), "{:?}", segs[1]);
        assert!(segs[0].iri_m_per_km.is_finite());
        // The stop lies in segment 2 (200-300 m): it lasts 10 s longer than the others.
        assert!(segs[2].t_end_s - segs[2].t_start_s > 19.0, "{:?}", segs[2]);
    }

    #[test]
    fn a_slow_pass_does_not_outvote_the_rest_of_the_segment() {
        // 40 m at 1 m/s read as class D (40 s), then 60 m at 20 m/s read as class B (3 s): by
        // samples D has 93 % of the segment, by length B has 60 %.
        let dt = 0.005;
        let slow_steps = 8000;
        let segs = run(slow_steps + 700, dt, |k, t| {
            let (v, class) = if k < slow_steps {
                (1.0, IsoClass::D)
            } else {
                (20.0, IsoClass::B)
            };
            estimate(t, v, 0.0, class, class.gd_geometric_mean_m3(), false)
        });
        assert!(segs[0].samples > 8000, "{:?}", segs[0]);
        assert_eq!(segs[0].class, Some(IsoClass::B), "{:?}", segs[0]);
        // Gd(n0): the mean class coordinate over the length, 60 % B and 40 % D.
        let coordinate = |c: IsoClass| class_coordinate(c.gd_geometric_mean_m3());
        let want = 0.6 * coordinate(IsoClass::B) + 0.4 * coordinate(IsoClass::D);
        assert!(
            (class_coordinate(segs[0].gd_n0_m3) - want).abs() < 0.01,
            "{:?}",
            segs[0]
        );
    }

    #[test]
    fn the_odometer_bridges_missing_speeds_and_holds_when_time_does_not_advance() {
        let mut o = Odometer::default();
        assert_eq!(o.advance(0.0, 10.0), 0.0);
        assert_eq!(o.advance(1.0, 20.0), 15.0);
        assert_eq!(o.advance(1.5, f64::NAN), 15.0);
        assert_eq!(o.advance(f64::NAN, 20.0), 15.0);
        // The gap is bridged from the last valid (t, v): 0.5 · (20 + 20) · 1 s.
        assert_eq!(o.advance(2.0, 20.0), 35.0);
        // A clock that goes back adds nothing, and the integral goes on from there.
        assert_eq!(o.advance(1.0, 20.0), 35.0);
        assert_eq!(o.advance(2.0, 20.0), 55.0);
        // Reversing reads as standing still.
        assert_eq!(o.advance(3.0, -5.0), 65.0);
        assert_eq!(o.distance_m(), 65.0);
    }

    #[test]
    fn positions_interpolate_along_the_odometer_and_hold_at_the_ends() {
        let t = Track::new(vec![(10.0, 45.0, 5.0), (110.0, 45.001, 5.002)]);
        assert_eq!(t.at(0.0), Some((45.0, 5.0)));
        let (lat, lon) = t.at(60.0).unwrap();
        assert!((lat - 45.0005).abs() < 1e-12 && (lon - 5.001).abs() < 1e-12);
        assert_eq!(t.at(500.0), Some((45.001, 5.002)));
        assert_eq!(Track::default().at(1.0), None);
    }

    #[test]
    fn a_bounded_track_keeps_the_latest_fixes_in_order() {
        let mut t = Track::bounded(3);
        for (x, lat) in [(0.0, 45.0), (10.0, 45.001), (20.0, 45.002), (30.0, 45.003)] {
            t.push(x, lat, 5.0);
        }
        // The first fix is gone: below the window the oldest kept one holds.
        assert_eq!(t.at(0.0), Some((45.001, 5.0)));
        assert!((t.at(25.0).unwrap().0 - 45.0025).abs() < 1e-12);
        // A fix behind the last is placed at the last distance, not before it.
        t.push(5.0, 45.004, 5.0);
        assert_eq!(t.at(1e9), Some((45.004, 5.0)));
        assert!((t.at(25.0).unwrap().0 - 45.0025).abs() < 1e-12);
        t.push(f64::NAN, 45.0, 5.0);
        assert_eq!(t.at(1e9), Some((45.004, 5.0)));
        t.clear();
        assert!(t.is_empty());
    }

    #[test]
    fn bad_lengths_are_refused() {
        assert!(Segmenter::new(5.0).is_err());
        assert!(Segmenter::new(f64::NAN).is_err());
    }
}
