//! The built-in simulator source: an endless (or `--duration`) drive over changing ISO 8608
//! roads and speeds, for 1–4 corners.
//!
//! # Design
//! - The drive is a chain of segments of `segment_s` seconds. Each segment is a plain
//!   [`ScenarioSpec`] (random ISO pieces of 100–300 m from the configured classes; holds and
//!   ramps between random speeds, starting at the speed the last segment ended with) run by the
//!   core's streaming [`DriveSimulator`], one per corner. Short segments keep the road grids
//!   small (a 60 s segment at 100 km/h is a 1.7 km road: ≈ 2.7 MB per corner at 5 mm), and the
//!   next segment is built on a helper thread while the current one is driven, so building
//!   never stalls the sample clock.
//! - Each segment starts and ends on a short flat piece, so the quarter car (which the core
//!   starts at rest) meets a settled car at the joint; time continues across segments.
//! - Left and right corners drive independent realisations of the same pieces (the road seed
//!   differs). A rear corner drives exactly its side's front road `wheelbase_m` behind: its road
//!   is the same pieces behind a flat lead-in longer by the wheelbase, which — piece `i` keeps
//!   its random stream `(seed, i)` and the wheelbase is a whole number of grid steps — puts the
//!   identical height profile `wheelbase_m` further along. At speed v the rear sees the front's
//!   road delayed by wheelbase/v, exactly, also while the speed changes.
//! - Every random choice comes from the core's deterministic [`Rng`], seeded from the config
//!   seed and the segment index: the same seed gives the same drive.

use std::thread::JoinHandle;

use roadprof_estimator::IsoClass;
use roadprof_estimator::drive::DriveSample;
use roadprof_estimator::sim::{
    DEFAULT_DX_M, DEFAULT_TRANSITION_M, DampingSchedule, DriveRoadSpec, DriveSimulator, KMH_TO_MPS,
    Rng, RoadPiece, RoadSpec, ScenarioSpec, SimulationOptions, SpeedProfile,
};
use roadprof_estimator::vehicle::{SensorNoise, VehicleConfig};
use roadprof_proto::Corner;

/// Flat road at the end of a segment, m (driven): lets the car settle before the next segment.
const SETTLE_M: f64 = 15.0;
/// Road beyond what the segment drives, m (driven).
const MARGIN_M: f64 = 10.0;

/// Parameters of the simulated tour.
#[derive(Debug, Clone)]
pub struct TourSettings {
    /// Segment length, s.
    pub segment_s: f64,
    /// Classes to draw from.
    pub classes: Vec<IsoClass>,
    /// Speed range, m/s.
    pub speed_mps: (f64, f64),
    /// Seed.
    pub seed: u64,
    /// Sensor noise.
    pub noise: SensorNoise,
    /// Wheelbase, m.
    pub wheelbase_m: f64,
    /// Drive length, s (0 = endless).
    pub duration_s: f64,
}

/// One segment: a simulator per corner and the speed it ends with.
struct Segment {
    sims: Vec<DriveSimulator>,
    end_speed_mps: f64,
}

/// The simulator source.
pub struct SimSource {
    vehicle: VehicleConfig,
    tour: TourSettings,
    corners: Vec<Corner>,
    current: Segment,
    next: Option<JoinHandle<Result<Segment, String>>>,
    index: u64,
    /// Drive time at the start of the current segment, s.
    t_offset_s: f64,
    /// Samples emitted in total.
    emitted: u64,
    /// Last emitted time, s.
    last_t_s: f64,
}

fn sim_options(vehicle: &VehicleConfig, noise: SensorNoise, noise_seed: u64) -> SimulationOptions {
    SimulationOptions::noisy_at(vehicle.sample_rate_hz, noise, noise_seed)
}

/// Builds segment `index` starting at `v0_mps` (None: drawn).
fn build_segment(
    vehicle: &VehicleConfig,
    tour: &TourSettings,
    corners: &[Corner],
    index: u64,
    v0_mps: Option<f64>,
) -> Result<Segment, String> {
    let mut rng = Rng::new(tour.seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let (vmin, vmax) = tour.speed_mps;
    let v0 = v0_mps.unwrap_or_else(|| rng.uniform_range(vmin, vmax));
    let t_end = tour.segment_s;
    // Speed: holds of 5-15 s and ramps of 0.5-1.5 m/s² between random targets.
    let mut pts = vec![(0.0, v0)];
    let (mut t, mut v) = (0.0, v0);
    while t < t_end {
        t += rng.uniform_range(5.0, 15.0);
        pts.push((t, v));
        let target = rng.uniform_range(vmin, vmax);
        t += (target - v).abs() / rng.uniform_range(0.5, 1.5);
        pts.push((t, target));
        v = target;
    }
    let speed = SpeedProfile::new(pts).map_err(|e| format!("speed profile: {e}"))?;
    let end_speed_mps = speed.speed_at(t_end);
    let driven_m = speed.distance_at(t_end);

    // Road pieces in full-size metres (the road generator's unit); scale models shrink them.
    let scale = vehicle.road_scale;
    let dx = DEFAULT_DX_M;
    // Lead-in at least one cross-fade long (the generator's rule for every piece), and half a
    // grid step off the grid so that piece boundaries never sit on a rounding edge.
    let lead_full = ((DEFAULT_TRANSITION_M / dx).ceil() + 2.0) * dx + 0.5 * dx;
    let wheelbase_full = (tour.wheelbase_m / scale / dx).round() * dx;
    let mut pieces = Vec::new();
    let iso_full = (driven_m - SETTLE_M) / scale - lead_full;
    let mut remaining = iso_full;
    let mut prev: Option<IsoClass> = None;
    while remaining > 1.0 {
        let len = rng.uniform_range(100.0, 300.0) / scale;
        let len = if remaining - len < 50.0 / scale {
            remaining
        } else {
            len
        };
        let pool: Vec<IsoClass> = tour
            .classes
            .iter()
            .copied()
            .filter(|c| Some(*c) != prev || tour.classes.len() == 1)
            .collect();
        let class = pool[rng.below(pool.len() as u64) as usize];
        pieces.push(RoadPiece::iso(class, len));
        prev = Some(class);
        remaining -= len;
    }
    pieces.push(RoadPiece::Flat {
        length_m: (SETTLE_M + MARGIN_M) / scale,
    });
    let left_seed = rng.next_u64();
    let right_seed = rng.next_u64();
    let noise_seed = rng.next_u64();
    let damping = DampingSchedule::constant(vehicle.quarter_car.c_nominal_ns_per_m)
        .map_err(|e| format!("damping: {e}"))?;
    let mut sims = Vec::with_capacity(corners.len());
    for corner in corners {
        let lead = if corner.is_rear() {
            lead_full + wheelbase_full
        } else {
            lead_full
        };
        let mut all = vec![RoadPiece::Flat { length_m: lead }];
        all.extend(pieces.iter().cloned());
        let seed = if matches!(corner, Corner::FL | Corner::RL) {
            left_seed
        } else {
            right_seed
        };
        let spec = ScenarioSpec {
            name: "tour".into(),
            description: format!("roadprof-acquisition tour segment {index}"),
            seed: tour.seed,
            vehicle: vehicle.name.clone(),
            road_scale: scale,
            duration_s: t_end,
            road: DriveRoadSpec {
                spatial: Some(RoadSpec::new(seed, all).scaled(scale)),
                temporal: None,
            },
            speed: speed.clone(),
            damping: damping.clone(),
        };
        let opts = sim_options(
            vehicle,
            tour.noise,
            noise_seed.wrapping_add(corner.index() as u64),
        );
        let sim = DriveSimulator::new(&spec, &vehicle.quarter_car, &opts)
            .map_err(|e| format!("segment {index}, {}: {e}", corner.name()))?;
        sims.push(sim);
    }
    Ok(Segment {
        sims,
        end_speed_mps,
    })
}

impl SimSource {
    /// Builds the first segment now and starts building the second.
    pub fn new(
        vehicle: VehicleConfig,
        tour: TourSettings,
        corners: Vec<Corner>,
    ) -> Result<Self, String> {
        let current = build_segment(&vehicle, &tour, &corners, 0, None)?;
        let mut s = SimSource {
            vehicle,
            tour,
            corners,
            current,
            next: None,
            index: 0,
            t_offset_s: 0.0,
            emitted: 0,
            last_t_s: f64::NEG_INFINITY,
        };
        s.prepare_next();
        Ok(s)
    }

    fn prepare_next(&mut self) {
        let vehicle = self.vehicle.clone();
        let tour = self.tour.clone();
        let corners = self.corners.clone();
        let index = self.index + 1;
        let v0 = self.current.end_speed_mps;
        self.next = Some(std::thread::spawn(move || {
            build_segment(&vehicle, &tour, &corners, index, Some(v0))
        }));
    }

    /// Sample rate, Hz.
    pub fn sample_rate_hz(&self) -> f64 {
        self.vehicle.sample_rate_hz
    }

    /// Fills `out[i]` for corner `i` of the configured corners; `Ok(false)` when the drive
    /// (`duration_s`) is over.
    pub fn next(&mut self, out: &mut [DriveSample]) -> Result<bool, String> {
        loop {
            let mut got = 0;
            let mut t_local = 0.0;
            for (sim, slot) in self.current.sims.iter_mut().zip(out.iter_mut()) {
                if let Some(s) = sim.next_sample() {
                    t_local = s.m.t_s;
                    *slot = s;
                    got += 1;
                }
            }
            if got == self.current.sims.len() {
                // Sample 0 of a later segment repeats the previous segment's last instant.
                let t = self.t_offset_s + t_local;
                if t <= self.last_t_s {
                    continue;
                }
                if self.tour.duration_s > 0.0 && t > self.tour.duration_s + 1e-9 {
                    return Ok(false);
                }
                for s in out.iter_mut().take(got) {
                    s.m.t_s = t;
                }
                self.last_t_s = t;
                self.emitted += 1;
                return Ok(true);
            }
            if self.current.sims.iter().any(DriveSimulator::failed) {
                return Err(format!("simulation of segment {} diverged", self.index));
            }
            // Segment over: switch to the prepared one.
            let handle = self.next.take().ok_or("no next segment")?;
            let next = handle
                .join()
                .map_err(|_| "segment builder panicked".to_string())??;
            self.t_offset_s += self.tour.segment_s;
            self.index += 1;
            self.current = next;
            self.prepare_next();
        }
    }
}

/// Converts km/h bounds to m/s.
pub fn kmh(range: [f64; 2]) -> (f64, f64) {
    (range[0] * KMH_TO_MPS, range[1] * KMH_TO_MPS)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn tour(duration_s: f64) -> TourSettings {
        TourSettings {
            segment_s: 10.0,
            classes: vec![IsoClass::B, IsoClass::D],
            speed_mps: (10.0, 20.0),
            seed: 3,
            noise: SensorNoise::NONE,
            wheelbase_m: 2.7,
            duration_s,
        }
    }

    #[test]
    fn rear_sees_the_front_road_a_wheelbase_later_and_time_runs_on() {
        let v = VehicleConfig::preset("sedan").unwrap();
        let mut src = SimSource::new(v, tour(25.0), Corner::ALL.to_vec()).unwrap();
        let mut buf = [DriveSample::default(); 4];
        let mut rows: Vec<[DriveSample; 4]> = Vec::new();
        while src.next(&mut buf).unwrap() {
            rows.push(buf);
        }
        // 0 .. 25 s at 200 Hz, strictly increasing, across two segment joints.
        assert_eq!(rows.len(), 25 * 200 + 1);
        assert!(rows.windows(2).all(|w| w[1][0].m.t_s > w[0][0].m.t_s));
        assert!((rows.last().unwrap()[0].m.t_s - 25.0).abs() < 1e-9);
        // Rear-left truth at t equals front-left truth where the front was a wheelbase earlier.
        let fs = 200.0;
        let mut checked = 0;
        for (i, r) in rows.iter().enumerate().take(1900).skip(400) {
            let v = r[0].m.v_mps;
            let delay = 2.7 / v * fs;
            let j = i as f64 - delay;
            let (j0, frac) = (j.floor() as usize, j - j.floor());
            let a = rows[j0][0].z_r_true_m.unwrap();
            let b = rows[j0 + 1][0].z_r_true_m.unwrap();
            let front = a + frac * (b - a);
            let rear = r[2].z_r_true_m.unwrap();
            // Interpolating the front's 200 Hz samples: a small error, far below the road's rms.
            assert!(
                (front - rear).abs() < 2e-4,
                "t {} {front} {rear}",
                r[0].m.t_s
            );
            checked += 1;
        }
        assert!(checked > 1000);
        // Left and right are different roads.
        let diff: f64 = rows[600..1200]
            .iter()
            .map(|r| (r[0].z_r_true_m.unwrap() - r[1].z_r_true_m.unwrap()).abs())
            .sum();
        assert!(diff > 1e-3);
    }

    #[test]
    fn same_seed_same_drive() {
        let v = VehicleConfig::preset("sedan").unwrap();
        let run = || {
            let mut src = SimSource::new(v.clone(), tour(12.0), vec![Corner::FL]).unwrap();
            let mut buf = [DriveSample::default(); 1];
            let mut z = Vec::new();
            while src.next(&mut buf).unwrap() {
                z.push(buf[0].m.z_def_m.to_bits());
            }
            z
        };
        assert_eq!(run(), run());
    }
}
