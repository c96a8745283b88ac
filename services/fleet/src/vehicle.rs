//! A simulated vehicle: a random walk over the [`Network`] at its own steady speed, summing up
//! every 100 m of its odometer into one [`SegmentMessage`] per corner, as a real gateway would
//! publish them.
//!
//! # Simulated, not estimated
//! A segment's values are the **simulator's segment summary**: the length-weighted truth of the
//! road it covered (across a junction, both roads by the length on each), with an error of the
//! estimator's measured size and structure:
//! - Gd(n0): each road covered is read at its nominal class coordinate plus the road's shared
//!   reading error over the stretch driven, on the corner's wheel track
//!   ([`crate::reading::RoadReading`]: a 100 m reading is off by 0.11 of a class, the same for
//!   every vehicle), plus the corner's constant bias N(0, [`CORNER_BIAS_SD`]) (its calibration's) and its own N(0, [`OWN_SD`]) per
//!   segment; the segment's Gd(n0) is the length-weighted geometric mean of these readings;
//! - class: the class of most of the length, each road read in the class of its reading (so a
//!   road near a class limit is read on the wrong side of it by most vehicles, as the estimator
//!   does);
//! - IRI: the length-weighted true IRI times (1 + b + ε): b is the corner's constant bias
//!   (its calibration's), N([`IRI_BIAS_MEAN`], [`IRI_BIAS_SD`]), ε ~ N(0, [`IRI_OWN_SD`]) per
//!   segment;
//! - waviness: the length-weighted true waviness + N(0, 0.05);
//! - events: none are simulated (0);
//! - positions (start, end and midpoint): on the road polyline plus a GNSS error of
//!   N(0, [`GNSS_SIGMA_M`]) east and north, one fix per position shared by the four corners.
//!
//! The full estimator (quarter-car simulation, observer, classifier per corner) does not run
//! here: a fleet of hundreds of vehicles in one process could not afford it.

use roadprof_estimator::IsoClass;
use roadprof_estimator::iso8608::{class_coordinate, gd_at_class_coordinate};
use roadprof_estimator::sim::Rng;
use roadprof_proto::zenoh::SegmentMessage;
use roadprof_proto::zenoh::WIRE_VERSION;
use roadprof_proto::{Corner, WireClass};

use crate::network::Network;

/// Length of a segment along the odometer, m (the gateway's default).
pub const SEGMENT_M: f64 = 100.0;
/// Standard deviation of a corner's constant reading bias, class coordinate (the suite's per
/// self-calibrated quarter car: 0.005–0.008).
pub const CORNER_BIAS_SD: f64 = 0.006;
/// Standard deviation of a corner's own reading error per segment, class coordinate (the suite:
/// 0.013–0.019 per car, the bias included).
pub const OWN_SD: f64 = 0.015;
/// Mean of a corner's constant relative IRI bias (`iri_eval --self-calibrate`: the estimate
/// is 2.3–2.9 % smooth on average, from the self-calibration's wheel parameters).
pub const IRI_BIAS_MEAN: f64 = -0.025;
/// Standard deviation of a corner's constant relative IRI bias (the same: 90 % of the 100 m
/// segments within 6.0–6.5 %).
pub const IRI_BIAS_SD: f64 = 0.03;
/// Standard deviation of a corner's own relative IRI error per segment (with the car known
/// exactly: median 1.1 %, p90 1.4 %).
pub const IRI_OWN_SD: f64 = 0.01;
/// Standard deviation of the GNSS error, m, east and north each.
pub const GNSS_SIGMA_M: f64 = 2.0;
/// Speed range of the vehicles, km/h.
pub const SPEED_KMH: (f64, f64) = (40.0, 60.0);

const M_PER_DEG: f64 = roadprof_estimator::sim::EARTH_RADIUS_M * std::f64::consts::PI / 180.0;

/// One vehicle driving the network.
#[derive(Debug, Clone)]
pub struct Vehicle {
    id: String,
    rng: Rng,
    speed_mps: f64,
    road: usize,
    /// Junction the vehicle drives towards.
    towards: usize,
    /// Position along the road from its `from` end, m.
    pos_m: f64,
    odometer_m: f64,
    t_s: f64,
    seg_start_m: f64,
    seg_start_t_s: f64,
    seg_start: (f64, f64),
    seg_mid: Option<(f64, f64)>,
    /// The stretches driven in the current segment: (road, from, to), m along the road.
    covered: Vec<(usize, f64, f64)>,
    /// Each corner's constant bias: reading (class coordinate) and relative IRI.
    bias: [(f64, f64); 4],
    segments: u64,
    last_truth: Option<SegmentTruth>,
}

impl Vehicle {
    /// Vehicle `id`, placed and paced from `seed` (its own stream: the same seed and id give
    /// the same drive).
    pub fn new(id: &str, network: &Network, seed: u64, index: u64) -> Vehicle {
        let mut rng = Rng::stream(seed ^ 0x5EED_F1EE7, index.wrapping_add(1));
        let n_roads = network.roads.len().max(1) as u64;
        let road = rng.below(n_roads) as usize;
        let (pos_m, towards) = match network.roads.get(road) {
            Some(r) => {
                let pos = rng.uniform_range(0.0, r.length_m());
                let towards = if rng.below(2) == 0 { r.to } else { r.from };
                (pos, towards)
            }
            None => (0.0, 0),
        };
        let speed_mps = rng.uniform_range(SPEED_KMH.0, SPEED_KMH.1) / 3.6;
        let bias = std::array::from_fn(|_| {
            (
                CORNER_BIAS_SD * rng.gaussian(),
                IRI_BIAS_MEAN + IRI_BIAS_SD * rng.gaussian(),
            )
        });
        let start = network.roads.get(road).map_or((0.0, 0.0), |r| r.at(pos_m));
        Vehicle {
            id: id.to_string(),
            rng,
            speed_mps,
            road,
            towards,
            pos_m,
            odometer_m: 0.0,
            t_s: 0.0,
            seg_start_m: 0.0,
            seg_start_t_s: 0.0,
            seg_start: start,
            seg_mid: None,
            covered: Vec::new(),
            bias,
            segments: 0,
            last_truth: None,
        }
    }

    /// The vehicle id.
    pub fn id(&self) -> &str {
        &self.id
    }

    /// Speed, m/s.
    pub fn speed_mps(&self) -> f64 {
        self.speed_mps
    }

    /// Distance driven, m.
    pub fn odometer_m(&self) -> f64 {
        self.odometer_m
    }

    /// Segments completed so far (each is four messages, one per corner).
    pub fn segments(&self) -> u64 {
        self.segments
    }

    /// The truth of the last completed segment (what its messages were drawn around).
    pub fn last_truth(&self) -> Option<SegmentTruth> {
        self.last_truth
    }

    /// True position now (lat, lon).
    pub fn position(&self, network: &Network) -> (f64, f64) {
        network
            .roads
            .get(self.road)
            .map_or(self.seg_start, |r| r.at(self.pos_m))
    }

    /// Drives for `dt_s` seconds; every completed segment gives its four corner messages
    /// (`stamp_ns` 0: the publisher stamps them).
    pub fn advance(&mut self, network: &Network, dt_s: f64) -> Vec<SegmentMessage> {
        let mut out = Vec::new();
        if network.roads.is_empty() || !(dt_s.is_finite() && dt_s > 0.0) {
            return out;
        }
        let mut remaining = self.speed_mps * dt_s;
        // Every step ends at a segment end, the midpoint, a junction or the time step's end.
        for _ in 0..10_000 {
            if remaining <= 1e-9 {
                break;
            }
            let Some(road) = network.roads.get(self.road) else {
                break;
            };
            let forward = self.towards == road.to;
            let to_junction = if forward {
                road.length_m() - self.pos_m
            } else {
                self.pos_m
            }
            .max(0.0);
            let to_end = self.seg_start_m + SEGMENT_M - self.odometer_m;
            let to_mid = self.seg_start_m + SEGMENT_M / 2.0 - self.odometer_m;
            let mut step = remaining.min(to_end).min(to_junction);
            if self.seg_mid.is_none() && to_mid > 0.0 {
                step = step.min(to_mid);
            }
            let step = step.max(0.0);
            let from_m = self.pos_m;
            self.pos_m += if forward { step } else { -step };
            self.odometer_m += step;
            self.t_s += step / self.speed_mps;
            remaining -= step;
            // The stretch goes on while the vehicle drives on along the same road (a turn back
            // at a dead end starts a new one).
            match self.covered.last_mut() {
                Some((r, a, to))
                    if *r == self.road
                        && *to == from_m
                        && (*to - *a) * (self.pos_m - from_m) >= 0.0 =>
                {
                    *to = self.pos_m
                }
                _ => self.covered.push((self.road, from_m, self.pos_m)),
            }
            if self.seg_mid.is_none() && to_mid - step <= 1e-9 {
                self.seg_mid = Some(road.at(self.pos_m));
            }
            if to_end - step <= 1e-9 {
                let end = road.at(self.pos_m);
                out.extend(self.finish_segment(network, end));
            }
            if to_junction - step <= 1e-9 {
                self.turn(network);
            }
        }
        out
    }

    /// At the junction `towards`: a random road on (not the one we came from, unless it is a
    /// dead end).
    fn turn(&mut self, network: &Network) {
        let junction = self.towards;
        let options: Vec<usize> = network
            .at_junction
            .get(junction)
            .map(|v| v.iter().copied().filter(|r| *r != self.road).collect())
            .unwrap_or_default();
        let next = if options.is_empty() {
            self.road
        } else {
            options[self.rng.below(options.len() as u64) as usize]
        };
        let Some(road) = network.roads.get(next) else {
            return;
        };
        self.road = next;
        if road.from == junction {
            self.pos_m = 0.0;
            self.towards = road.to;
        } else {
            self.pos_m = road.length_m();
            self.towards = road.from;
        }
    }

    fn gnss(&mut self, p: (f64, f64)) -> (f64, f64) {
        let north = self.rng.gaussian() * GNSS_SIGMA_M;
        let east = self.rng.gaussian() * GNSS_SIGMA_M;
        (
            p.0 + north / M_PER_DEG,
            p.1 + east / (M_PER_DEG * p.0.to_radians().cos()),
        )
    }

    fn finish_segment(&mut self, network: &Network, end: (f64, f64)) -> Vec<SegmentMessage> {
        let lengths: Vec<(usize, f64)> = self
            .covered
            .iter()
            .map(|&(r, a, b)| (r, (b - a).abs()))
            .collect();
        let truth = SegmentTruth::of(network, &lengths);
        let start = self.gnss(self.seg_start);
        let mid_true = self.seg_mid.unwrap_or(end);
        let mid = self.gnss(mid_true);
        let end_fix = self.gnss(end);
        let mut out = Vec::with_capacity(4);
        for corner in Corner::ALL {
            let (reading_bias, iri_bias) = self.bias[corner.index()];
            let own = reading_bias + OWN_SD * self.rng.gaussian();
            let read = read_segment(network, &self.covered, track(corner), own);
            let (class_index, gd) = read.map_or((truth.class.index(), truth.gd_n0_m3), |r| {
                (r.class.index(), r.gd_n0_m3)
            });
            let iri_error = iri_bias + IRI_OWN_SD * self.rng.gaussian();
            let iri = (truth.iri_m_per_km * (1.0 + iri_error)).max(0.0);
            let waviness = truth.waviness + 0.05 * self.rng.gaussian();
            out.push(SegmentMessage {
                v: WIRE_VERSION,
                vehicle: self.id.clone(),
                corner,
                start_m: self.seg_start_m,
                end_m: self.odometer_m,
                t_start_s: self.seg_start_t_s,
                t_end_s: self.t_s,
                class: WireClass::from_index(class_index),
                gd_n0_m3: Some(gd),
                waviness: Some(waviness),
                iri_m_per_km: Some(iri),
                events: 0,
                lat_deg: Some(mid.0),
                lon_deg: Some(mid.1),
                stamp_ns: 0,
                start_lat_deg: Some(start.0),
                start_lon_deg: Some(start.1),
                end_lat_deg: Some(end_fix.0),
                end_lon_deg: Some(end_fix.1),
            });
        }
        self.segments += 1;
        self.last_truth = Some(truth);
        self.seg_start_m = self.odometer_m;
        self.seg_start_t_s = self.t_s;
        self.seg_start = end;
        self.seg_mid = None;
        self.covered.clear();
        out
    }
}

/// The class index with the most length in `by_class`; the rougher one on a tie (`max_by`
/// keeps the last of equals), as the estimator's segments decide.
fn majority(by_class: &[f64; 8]) -> usize {
    (0..8)
        .max_by(|&a, &b| by_class[a].total_cmp(&by_class[b]))
        .unwrap_or(0)
}

/// The wheel track a corner runs on: 0 left, 1 right.
fn track(corner: Corner) -> usize {
    match corner {
        Corner::FL | Corner::RL => 0,
        Corner::FR | Corner::RR => 1,
    }
}

/// A segment as one corner reads it: its class and Gd(n0).
#[derive(Debug, Clone, Copy, PartialEq)]
struct SegmentReading {
    class: IsoClass,
    gd_n0_m3: f64,
}

/// What a corner on `track` with its own error `own` (class coordinate) reads of the stretches
/// `covered` (road, from, to): each road at its nominal level plus its shared reading error
/// ([`crate::reading::RoadReading::error_over`]) and `own`, the class of most of the length (a
/// tie gives the rougher class, as the estimator's segments do) and the geometric mean of
/// Gd(n0) by length; `None` when no known road is covered.
fn read_segment(
    network: &Network,
    covered: &[(usize, f64, f64)],
    track: usize,
    own: f64,
) -> Option<SegmentReading> {
    let mut by_class = [0.0f64; 8];
    let (mut total, mut coordinate) = (0.0, 0.0);
    for &(r, a, b) in covered {
        let Some(road) = network.roads.get(r) else {
            continue;
        };
        let len = (b - a).abs();
        let k = class_coordinate(road.gd_n0_m3) + road.reading.error_over(track, a, b) + own;
        let class = IsoClass::classify_gd(gd_at_class_coordinate(k))?;
        by_class[class.index()] += len;
        total += len;
        coordinate += len * k;
    }
    if total <= 0.0 {
        return None;
    }
    Some(SegmentReading {
        class: IsoClass::from_index(majority(&by_class))?,
        gd_n0_m3: gd_at_class_coordinate(coordinate / total),
    })
}

/// The length-weighted truth of a stretch covering several roads.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SegmentTruth {
    /// Majority class by length.
    pub class: IsoClass,
    /// Geometric mean of Gd(n0) by length, m³.
    pub gd_n0_m3: f64,
    /// Mean IRI by length, m/km.
    pub iri_m_per_km: f64,
    /// Mean waviness by length.
    pub waviness: f64,
}

impl SegmentTruth {
    /// Truth of `covered` (road index, length m); unknown roads are skipped, and a stretch with
    /// no known road reads as class C with the C band's centre (never reached from `advance`).
    pub fn of(network: &Network, covered: &[(usize, f64)]) -> SegmentTruth {
        let mut by_class = [0.0f64; 8];
        let (mut total, mut log_gd, mut iri, mut w) = (0.0, 0.0, 0.0, 0.0);
        for &(r, len) in covered {
            let Some(road) = network.roads.get(r) else {
                continue;
            };
            by_class[road.class.index()] += len;
            total += len;
            log_gd += len * road.gd_n0_m3.ln();
            iri += len * road.iri_m_per_km;
            w += len * road.waviness;
        }
        if total <= 0.0 {
            return SegmentTruth {
                class: IsoClass::C,
                gd_n0_m3: IsoClass::C.gd_geometric_mean_m3(),
                iri_m_per_km: 0.0,
                waviness: 2.0,
            };
        }
        SegmentTruth {
            class: IsoClass::from_index(majority(&by_class)).unwrap_or(IsoClass::C),
            gd_n0_m3: (log_gd / total).exp(),
            iri_m_per_km: iri / total,
            waviness: w / total,
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::network::NetworkSpec;

    #[test]
    fn a_vehicle_emits_four_corners_every_hundred_metres_on_the_network() {
        let net = Network::generate(&NetworkSpec::default()).unwrap();
        let mut v = Vehicle::new("v0001", &net, 7, 1);
        let mut msgs = Vec::new();
        // 10 minutes in 0.25 s steps: ≈ 8 km, several junctions.
        for _ in 0..2400 {
            msgs.extend(v.advance(&net, 0.25));
        }
        let km = v.odometer_m() / 1000.0;
        assert!((6.0..=10.5).contains(&km), "{km} km");
        assert_eq!(msgs.len() as u64, 4 * v.segments());
        assert_eq!(v.segments(), (v.odometer_m() / SEGMENT_M).floor() as u64);
        let mut wrong = 0;
        for (k, m) in msgs.iter().enumerate() {
            assert_eq!(m.vehicle, "v0001");
            assert_eq!(m.corner, Corner::ALL[k % 4]);
            assert!((m.end_m - m.start_m - SEGMENT_M).abs() < 1e-6);
            assert!(m.t_end_s > m.t_start_s);
            for p in [
                (m.lat_deg.unwrap(), m.lon_deg.unwrap()),
                (m.start_lat_deg.unwrap(), m.start_lon_deg.unwrap()),
                (m.end_lat_deg.unwrap(), m.end_lon_deg.unwrap()),
            ] {
                // GNSS error σ = 2 m each way: 12 m is beyond 4σ of the radial error.
                assert!(net.distance_to_road_m(p) < 12.0);
            }
            let truth_class = net.roads.iter().map(|r| r.class).collect::<Vec<_>>();
            assert!(
                truth_class
                    .iter()
                    .any(|c| Some(c.index()) == m.class.map(|w| w.index()))
            );
            if m.iri_m_per_km.unwrap() <= 0.0 {
                wrong += 1;
            }
        }
        assert_eq!(wrong, 0);
        // Same seed and index, same drive.
        let mut again = Vehicle::new("v0001", &net, 7, 1);
        let mut msgs2 = Vec::new();
        for _ in 0..2400 {
            msgs2.extend(again.advance(&net, 0.25));
        }
        assert_eq!(msgs, msgs2);
    }

    #[test]
    fn the_truth_of_a_stretch_across_two_roads_is_length_weighted() {
        let net = Network::generate(&NetworkSpec::default()).unwrap();
        let (a, b) = (&net.roads[0], &net.roads[1]);
        let t = SegmentTruth::of(&net, &[(0, 70.0), (1, 30.0)]);
        assert_eq!(t.class, a.class);
        let iri = 0.7 * a.iri_m_per_km + 0.3 * b.iri_m_per_km;
        assert!((t.iri_m_per_km - iri).abs() < 1e-9);
        let gd = (0.7 * a.gd_n0_m3.ln() + 0.3 * b.gd_n0_m3.ln()).exp();
        assert!((t.gd_n0_m3 / gd - 1.0).abs() < 1e-9);
    }

    #[test]
    fn class_errors_are_the_estimators_and_shared_along_a_wheel_track() {
        let net = Network::generate(&NetworkSpec::default()).unwrap();
        let mut v = Vehicle::new("v", &net, 3, 0);
        let (mut n, mut off, mut iri_err) = (0u32, 0u32, 0.0);
        let mut gd_err = Vec::new();
        // Segments whose corners on the same track, and on the other, agree in class.
        let (mut same_track, mut other_track, mut segments) = (0u32, 0u32, 0u32);
        for _ in 0..40_000 {
            // 0.5 s is at most 8.4 m: never two segments in one step.
            let msgs = v.advance(&net, 0.5);
            let Some(truth) = v.last_truth() else {
                continue;
            };
            for m in &msgs {
                n += 1;
                let c = m.class.unwrap().index() as i64;
                let d = (c - truth.class.index() as i64).abs();
                assert!(d <= 1);
                off += d as u32;
                iri_err += (m.iri_m_per_km.unwrap() / truth.iri_m_per_km - 1.0).abs();
                gd_err.push(
                    (class_coordinate(m.gd_n0_m3.unwrap()) - class_coordinate(truth.gd_n0_m3))
                        .abs(),
                );
            }
            if let [fl, fr, rl, _rr] = msgs.as_slice() {
                segments += 1;
                same_track += u32::from(fl.class == rl.class);
                other_track += u32::from(fl.class == fr.class);
            }
        }
        assert!(n > 4000, "{n}");
        // The suite's smoothed 100 m segments: 7.3–10.1 % off on in-class and urban drives.
        let share = f64::from(off) / f64::from(n);
        assert!((0.05..0.13).contains(&share), "{off} of {n}");
        // Their median Gd(n0) error, 0.058–0.081 of a class.
        gd_err.sort_by(f64::total_cmp);
        let median = gd_err[gd_err.len() / 2];
        assert!((0.055..0.095).contains(&median), "{median}");
        // A front and a rear wheel read the same road; the two sides read two realisations.
        let same = f64::from(same_track) / f64::from(segments);
        let other = f64::from(other_track) / f64::from(segments);
        assert!(same > 0.95, "same track {same}");
        assert!(other < same - 0.05, "other track {other}, same {same}");
        // One vehicle's four corner biases about −2.5 % ± 3 %: a mean |error| of a few %.
        let mean = iri_err / f64::from(n);
        assert!((0.01..0.06).contains(&mean), "{mean}");
    }

    #[test]
    fn a_corners_iri_error_is_mostly_its_constant_bias() {
        let net = Network::generate(&NetworkSpec::default()).unwrap();
        // Per corner of 40 vehicles: the mean and the spread of its relative IRI errors.
        let (mut means, mut spreads) = (Vec::new(), Vec::new());
        for k in 0..40 {
            let mut v = Vehicle::new("v", &net, 11, k);
            let mut errors: [Vec<f64>; 4] = Default::default();
            for _ in 0..1200 {
                let msgs = v.advance(&net, 0.5);
                let Some(truth) = v.last_truth() else {
                    continue;
                };
                for m in &msgs {
                    let e = m.iri_m_per_km.unwrap() / truth.iri_m_per_km - 1.0;
                    errors[m.corner.index()].push(e);
                }
            }
            for e in &errors {
                assert!(e.len() > 50, "{} segments", e.len());
                let mean = e.iter().sum::<f64>() / e.len() as f64;
                let var = e.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / e.len() as f64;
                means.push(mean);
                spreads.push(var.sqrt());
            }
        }
        let n = means.len() as f64;
        let mean = means.iter().sum::<f64>() / n;
        let between = (means.iter().map(|m| (m - mean).powi(2)).sum::<f64>() / n).sqrt();
        let within = spreads.iter().sum::<f64>() / n;
        assert!((-0.035..-0.015).contains(&mean), "mean {mean}");
        assert!(
            (0.022..0.038).contains(&between),
            "between corners {between}"
        );
        assert!((0.007..0.013).contains(&within), "within a corner {within}");
    }
}
