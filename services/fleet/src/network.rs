//! The shared synthetic road network: a jittered grid of junctions joined by bent roads, each
//! road with its true ISO 8608 class, Gd(n0), waviness and IRI.
//!
//! # How it is made (all from one seed)
//! - **Junctions**: `cols × rows` (default 5 × 4) on a grid whose column and row gaps are drawn
//!   in 450–1000 m, each junction moved by up to ±60 m east and north; the grid is centred on
//!   [`NetworkSpec::centre`] (default 45.19 N, 5.72 E).
//! - **Roads**: one between every pair of grid neighbours (default 16 east–west + 15 north–south
//!   = 31 roads of about 450–1100 m), a polyline with 0–2 bends whose vertices sit up to ±50 m
//!   off the straight line. Parallel roads are then more than 200 m apart; roads only come
//!   close at the junction they share.
//! - **Truth**: each road draws a class (A 14 %, B 24 %, C 24 %, D 18 %, E 13 %, F 7 %), a
//!   Gd(n0) log-uniform anywhere inside the class band (geometric mean ×/÷ 2), a waviness in
//!   1.8–2.2, and its **IRI is computed, not assumed**: the estimator's ISO 8608 road generator
//!   ([`RoadSpec`], seeded per road so every vehicle sees the same road) makes the road's
//!   profile (grid 2 cm, the default band), and the estimator's IRI ([`iri_profile`], the Golden
//!   Car at 80 km/h) is run over it.
//! - **Reading**: each road also draws, on a stream of its own, how the estimator reads it
//!   ([`RoadReading`]): the part of a segment's error every vehicle on the road shares.

use roadprof_estimator::IsoClass;
use roadprof_estimator::iri::iri_profile;
use roadprof_estimator::sim::{Rng, RoadPiece, RoadSpec, great_circle_m};
use serde::Serialize;

use crate::FleetError;
use crate::reading::RoadReading;

/// Default centre of the network (Grenoble), degrees.
pub const DEFAULT_CENTRE: (f64, f64) = (45.19, 5.72);
/// Grid step of the profile each road's IRI is computed on, m (fine enough for the default
/// band's shortest wavelength, 0.35 m, and for the IRI's 0.25 m base).
pub const PROFILE_DX_M: f64 = 0.02;
/// Metres per degree of latitude (mean Earth radius).
const M_PER_DEG: f64 = roadprof_estimator::sim::EARTH_RADIUS_M * std::f64::consts::PI / 180.0;

/// Share of roads per class, A..F (sums to 100).
const CLASS_WEIGHTS: [(IsoClass, u64); 6] = [
    (IsoClass::A, 14),
    (IsoClass::B, 24),
    (IsoClass::C, 24),
    (IsoClass::D, 18),
    (IsoClass::E, 13),
    (IsoClass::F, 7),
];

/// What network to make.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NetworkSpec {
    /// Seed of everything (layout, truth, profiles).
    pub seed: u64,
    /// Centre (lat, lon), degrees.
    pub centre: (f64, f64),
    /// Junction columns (west to east), at least 2.
    pub cols: usize,
    /// Junction rows (south to north), at least 2.
    pub rows: usize,
}

impl Default for NetworkSpec {
    fn default() -> NetworkSpec {
        NetworkSpec {
            seed: 1,
            centre: DEFAULT_CENTRE,
            cols: 5,
            rows: 4,
        }
    }
}

/// One road of the network with its truth.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Road {
    /// Index in [`Network::roads`].
    pub id: usize,
    /// Junction at the polyline's start.
    pub from: usize,
    /// Junction at the polyline's end.
    pub to: usize,
    /// Polyline (lat, lon), degrees, from `from` to `to`.
    pub points: Vec<(f64, f64)>,
    /// Distance along the polyline to each vertex, m (first 0).
    pub along_m: Vec<f64>,
    /// True ISO 8608 class.
    pub class: IsoClass,
    /// True Gd(n0), m³ (inside the class band).
    pub gd_n0_m3: f64,
    /// True waviness w.
    pub waviness: f64,
    /// True IRI of the road's generated profile, m/km.
    pub iri_m_per_km: f64,
    /// How the estimator reads this road: the error every vehicle on it shares (not part of
    /// the truth written out).
    #[serde(skip)]
    pub reading: RoadReading,
}

impl Road {
    /// Length along the polyline, m.
    pub fn length_m(&self) -> f64 {
        self.along_m.last().copied().unwrap_or(0.0)
    }

    /// Position `d_m` along the road from its start (clamped to the road), (lat, lon).
    pub fn at(&self, d_m: f64) -> (f64, f64) {
        let n = self.points.len();
        if n < 2 || d_m.is_nan() || d_m <= 0.0 {
            return self.points.first().copied().unwrap_or((0.0, 0.0));
        }
        if d_m >= self.length_m() {
            return self.points[n - 1];
        }
        let i = self.along_m.partition_point(|a| *a <= d_m).clamp(1, n - 1);
        let (a, b) = (self.points[i - 1], self.points[i]);
        let leg = self.along_m[i] - self.along_m[i - 1];
        let f = if leg > 0.0 {
            ((d_m - self.along_m[i - 1]) / leg).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (a.0 + f * (b.0 - a.0), a.1 + f * (b.1 - a.1))
    }

    /// The junction at the other end from `junction`.
    pub fn other_end(&self, junction: usize) -> usize {
        if junction == self.from {
            self.to
        } else {
            self.from
        }
    }
}

/// The network: junctions, roads and which roads meet at each junction.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Network {
    /// The spec's seed.
    pub seed: u64,
    /// Junction positions (lat, lon), degrees.
    pub junctions: Vec<(f64, f64)>,
    /// The roads.
    pub roads: Vec<Road>,
    /// Roads meeting at each junction (indices into `roads`).
    pub at_junction: Vec<Vec<usize>>,
}

/// Local east/north metres around `centre` to (lat, lon).
fn to_lat_lon(centre: (f64, f64), east_m: f64, north_m: f64) -> (f64, f64) {
    let lat = centre.0 + north_m / M_PER_DEG;
    let lon = centre.1 + east_m / (M_PER_DEG * centre.0.to_radians().cos());
    (lat, lon)
}

fn draw_class(rng: &mut Rng) -> IsoClass {
    let total: u64 = CLASS_WEIGHTS.iter().map(|(_, w)| w).sum();
    let mut pick = rng.below(total);
    for (class, w) in CLASS_WEIGHTS {
        if pick < w {
            return class;
        }
        pick -= w;
    }
    IsoClass::C
}

/// IRI of a road's generated profile (the estimator's generator and IRI), m/km.
fn profile_iri(
    seed: u64,
    class: IsoClass,
    length_m: f64,
    gd_n0_m3: f64,
    waviness: f64,
) -> Result<f64, FleetError> {
    let mut spec = RoadSpec::new(
        seed,
        vec![RoadPiece::Iso {
            class,
            length_m,
            gd_n0_m3,
            waviness,
        }],
    );
    spec.dx_m = PROFILE_DX_M;
    let road = spec
        .build()
        .map_err(|e| FleetError::Network(format!("road profile (seed {seed}): {e}")))?;
    let report = iri_profile(road.grid(), road.grid_dx_m(), 0.0, 100.0)
        .map_err(|e| FleetError::Network(format!("road IRI (seed {seed}): {e}")))?;
    Ok(report.summary.iri_m_per_km)
}

impl Network {
    /// Generates the network of `spec` (deterministic: the same spec gives the same network).
    pub fn generate(spec: &NetworkSpec) -> Result<Network, FleetError> {
        if spec.cols < 2 || spec.rows < 2 || spec.cols * spec.rows > 400 {
            return Err(FleetError::Network(format!(
                "network of {} × {} junctions: need 2..=20 each way (at most 400)",
                spec.cols, spec.rows
            )));
        }
        let mut layout = Rng::stream(spec.seed, 1);
        let gaps = |n: usize, rng: &mut Rng| -> Vec<f64> {
            let mut at = vec![0.0];
            for _ in 1..n {
                let last = at.last().copied().unwrap_or(0.0);
                at.push(last + rng.uniform_range(450.0, 1000.0));
            }
            let mid = at.last().copied().unwrap_or(0.0) / 2.0;
            at.iter().map(|x| x - mid).collect()
        };
        let xs = gaps(spec.cols, &mut layout);
        let ys = gaps(spec.rows, &mut layout);
        let mut local = Vec::with_capacity(spec.cols * spec.rows);
        for &y in &ys {
            for &x in &xs {
                local.push((
                    x + layout.uniform_range(-60.0, 60.0),
                    y + layout.uniform_range(-60.0, 60.0),
                ));
            }
        }
        let junctions: Vec<(f64, f64)> = local
            .iter()
            .map(|&(e, n)| to_lat_lon(spec.centre, e, n))
            .collect();
        let mut pairs = Vec::new();
        for r in 0..spec.rows {
            for c in 0..spec.cols {
                let j = r * spec.cols + c;
                if c + 1 < spec.cols {
                    pairs.push((j, j + 1));
                }
                if r + 1 < spec.rows {
                    pairs.push((j, j + spec.cols));
                }
            }
        }
        let mut truth = Rng::stream(spec.seed, 2);
        let mut roads = Vec::with_capacity(pairs.len());
        let mut at_junction = vec![Vec::new(); junctions.len()];
        for (id, (a, b)) in pairs.into_iter().enumerate() {
            let (pa, pb) = (local[a], local[b]);
            let (dx, dy) = (pb.0 - pa.0, pb.1 - pa.1);
            let len = (dx * dx + dy * dy).sqrt().max(1.0);
            let (nx, ny) = (-dy / len, dx / len);
            let bends = layout.below(3) as usize;
            let mut pts = vec![junctions[a]];
            for k in 1..=bends {
                let f = k as f64 / (bends + 1) as f64;
                let off = layout.uniform_range(-50.0, 50.0);
                pts.push(to_lat_lon(
                    spec.centre,
                    pa.0 + f * dx + off * nx,
                    pa.1 + f * dy + off * ny,
                ));
            }
            pts.push(junctions[b]);
            let mut along = vec![0.0];
            for w in pts.windows(2) {
                let last = along.last().copied().unwrap_or(0.0);
                along.push(last + great_circle_m(w[0], w[1]));
            }
            let length = along.last().copied().unwrap_or(0.0);
            let class = draw_class(&mut truth);
            let g = class.gd_geometric_mean_m3();
            let gd = truth.uniform_range((g / 2.0).ln(), (g * 2.0).ln()).exp();
            let waviness = truth.uniform_range(1.8, 2.2);
            let profile_seed = spec.seed.wrapping_mul(1_000_003).wrapping_add(id as u64);
            let iri = profile_iri(profile_seed, class, length, gd, waviness)?;
            at_junction[a].push(id);
            at_junction[b].push(id);
            roads.push(Road {
                id,
                from: a,
                to: b,
                points: pts,
                along_m: along,
                class,
                gd_n0_m3: gd,
                waviness,
                iri_m_per_km: iri,
                reading: RoadReading::generate(spec.seed, id, length),
            });
        }
        Ok(Network {
            seed: spec.seed,
            junctions,
            roads,
            at_junction,
        })
    }

    /// Total length of road, m.
    pub fn length_m(&self) -> f64 {
        self.roads.iter().map(Road::length_m).sum()
    }

    /// Distance from `p` (lat, lon) to the nearest road, m (within a few cm over the network's
    /// extent: local flat-earth projection per leg).
    pub fn distance_to_road_m(&self, p: (f64, f64)) -> f64 {
        let mut best = f64::INFINITY;
        for road in &self.roads {
            for w in road.points.windows(2) {
                best = best.min(point_to_leg_m(p, w[0], w[1]));
            }
        }
        best
    }
}

/// Distance from `p` to the straight leg `a`–`b`, m (local projection around `a`).
fn point_to_leg_m(p: (f64, f64), a: (f64, f64), b: (f64, f64)) -> f64 {
    let k = a.0.to_radians().cos();
    let local = |q: (f64, f64)| ((q.1 - a.1) * M_PER_DEG * k, (q.0 - a.0) * M_PER_DEG);
    let (bx, by) = local(b);
    let (px, py) = local(p);
    let l2 = bx * bx + by * by;
    let t = if l2 > 0.0 {
        ((px * bx + py * by) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    ((px - t * bx).powi(2) + (py - t * by).powi(2)).sqrt()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn the_default_network_is_deterministic_and_as_documented() {
        let spec = NetworkSpec::default();
        let a = Network::generate(&spec).unwrap();
        let b = Network::generate(&spec).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.roads.len(), 31);
        for r in &a.roads {
            let l = r.length_m();
            assert!((300.0..=1500.0).contains(&l), "road {} is {l} m", r.id);
            let (lo, hi) = (r.class.gd_lower_m3(), r.class.gd_upper_m3());
            assert!(r.gd_n0_m3 >= lo && r.gd_n0_m3 <= hi);
            assert!(r.iri_m_per_km.is_finite() && r.iri_m_per_km > 0.0);
            assert_eq!(r.at(0.0), r.points[0]);
            assert_eq!(r.at(l + 5.0), *r.points.last().unwrap());
        }
        // Rougher classes have a higher IRI (the profile's, computed).
        let mean = |c: IsoClass| {
            let v: Vec<f64> = a
                .roads
                .iter()
                .filter(|r| r.class == c)
                .map(|r| r.iri_m_per_km)
                .collect();
            v.iter().sum::<f64>() / v.len().max(1) as f64
        };
        assert!(mean(IsoClass::B) < mean(IsoClass::C));
        assert!(mean(IsoClass::C) < mean(IsoClass::D));
        let other = Network::generate(&NetworkSpec { seed: 2, ..spec }).unwrap();
        assert_ne!(a.junctions, other.junctions);
    }

    #[test]
    fn roads_are_apart_except_at_junctions() {
        let n = Network::generate(&NetworkSpec::default()).unwrap();
        for r in &n.roads {
            // Sample the road away from its ends; no other road within 60 m unless it shares
            // the junction we are near.
            let l = r.length_m();
            let mut d = 100.0;
            while d < l - 100.0 {
                let p = r.at(d);
                for o in &n.roads {
                    if o.id == r.id {
                        continue;
                    }
                    let dist = o
                        .points
                        .windows(2)
                        .map(|w| point_to_leg_m(p, w[0], w[1]))
                        .fold(f64::INFINITY, f64::min);
                    assert!(
                        dist > 60.0,
                        "road {} at {d} m is {dist} m from road {}",
                        r.id,
                        o.id
                    );
                }
                d += 20.0;
            }
        }
        assert!(n.distance_to_road_m(n.roads[0].at(50.0)) < 0.01);
    }

    #[test]
    fn bad_specs_are_refused() {
        let bad = NetworkSpec {
            cols: 1,
            ..NetworkSpec::default()
        };
        assert!(Network::generate(&bad).is_err());
    }
}
