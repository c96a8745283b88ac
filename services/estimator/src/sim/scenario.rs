//! The named test drives of roadprof, after the paper's experiments (Sec. IV), plus urban,
//! highway and identification drives.
//!
//! | name | paper | road | speed | damping | duration |
//! |---|---|---|---|---|---|
//! | `sine` | Test #1 | temporal sine 7 Hz, 10 cm | 30 km/h | nominal (passive) | 30 s |
//! | `bumps` | Test #2 | five 1−cos bumps (3–6 cm, 1.5–3 m) on a flat road | 30 km/h | random levels, 4–10 s dwell | 35 s |
//! | `damping-steps` | Test #3 | ISO D | 30 km/h | low → medium → high, every 20 s | 60 s |
//! | `random-iso` | Sec. IV-B test 1 | random A–F sequence (each at least once), 100–250 m | 30 km/h | nominal | 260 s |
//! | `speed-step` | Sec. IV-B test 2 | A for 15 s, then D | 30 → 80 km/h step at 45 s | nominal | 75 s |
//! | `chirp` | Fig. 11 | temporal stepped sine 1–12 Hz, 10 s each, 5 mm | 30 km/h | nominal | 120 s |
//! | `urban` | — | random A–E, 100–250 m | 15–60 km/h, ramps ≤ 2 m/s², one 3–6 s stop | random levels, 10–30 s dwell | 300 s |
//! | `highway` | — | random A–D, 300–800 m | 90–120 km/h, ramps ≤ 0.8 m/s² | nominal | 300 s |
//! | `calibration` | — | ISO C + multisine 0.5–30 Hz (0.05 Hz spacing), 2 mm rms | 30 km/h | nominal | 120 s |
//!
//! # Design choices
//! - A [`ScenarioSpec`] is plain data holding everything needed to regenerate the drive
//!   (seeds, road pieces with their Gd(n0), speed breakpoints, damping schedule), so the CLI
//!   writes it as a JSON sidecar and reading it back reproduces the drive bit for bit.
//! - Every random choice is drawn from `Rng::new(seed)` in a fixed order; the road's phases and
//!   the multisine's phases get their own seeds drawn from it first, and log-uniform Gd draws
//!   use a separate derived generator, so the option does not move the other choices.
//! - Scale models (`VehicleConfig::road_scale`, 0.2 for the 1:5 rig car): road heights and
//!   road lengths (wavelengths, bumps) are scaled; speeds and the time structure are kept, so
//!   "A for 15 s" stays 15 s and a segment lasts as long as on the full-size car. The spec
//!   stores full-size piece lengths (driven length / scale) and the scale factors.
//! - Damping levels come from `vehicle.quarter_car.damping_levels_ns_per_m` (sorted; low = the
//!   smallest, high = the largest, medium = the one nearest the nominal), or nominal × 0.5/1/2
//!   when the vehicle lists none. "Passive"/"constant" drives use the nominal coefficient.
//! - The spatial road is made 10 m (driven) longer than the drive needs, so the last sample is
//!   still on it.

use serde::{Deserialize, Serialize};

use crate::error::{EstimatorError, Result, check_range};
use crate::iso8608::IsoClass;
use crate::pipeline::FeatureKind;
use crate::sim::quarter_car::DampingSchedule;
use crate::sim::rng::Rng;
use crate::sim::road::{GdChoice, RoadFeature, RoadPiece, RoadSpec, WAVINESS_RANGE};
use crate::sim::speed::{DriveRoadSpec, KMH_TO_MPS, SpeedProfile, TemporalRoadSpec};
use crate::vehicle::VehicleConfig;

/// Names of the built-in scenarios.
pub const SCENARIO_NAMES: &[&str] = &[
    "sine",
    "bumps",
    "damping-steps",
    "random-iso",
    "speed-step",
    "chirp",
    "urban",
    "highway",
    "calibration",
];

/// Extra road length beyond what the drive covers, m (driven).
const ROAD_MARGIN_M: f64 = 10.0;

/// Everything needed to reproduce one simulated drive.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioSpec {
    /// Scenario name (one of [`SCENARIO_NAMES`] for built-in ones).
    pub name: String,
    /// What the drive is, in words.
    pub description: String,
    /// Seed the random choices were drawn from.
    pub seed: u64,
    /// Vehicle the scenario was built for (its name).
    pub vehicle: String,
    /// Road scale applied (1 = full size).
    pub road_scale: f64,
    /// Length of the drive, s.
    pub duration_s: f64,
    /// The road: spatial part, temporal part, or both.
    pub road: DriveRoadSpec,
    /// Speed over time.
    pub speed: SpeedProfile,
    /// Damping coefficient over time.
    pub damping: DampingSchedule,
}

impl ScenarioSpec {
    /// Checks every part; the error names the first bad field.
    pub fn validate(&self) -> Result<()> {
        check_range(
            "duration_s",
            self.duration_s,
            1e-6,
            1e9,
            "0 < duration_s <= 1e9 s",
        )?;
        check_range("road_scale", self.road_scale, 1e-3, 1e3, "0.001 .. 1000")?;
        if let Some(s) = &self.road.spatial {
            s.validate()?;
        }
        if let Some(t) = &self.road.temporal {
            t.validate()?;
        }
        Ok(())
    }
}

/// Options of the scenario builder.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScenarioOptions {
    /// How each ISO segment's Gd(n0) is chosen inside its class.
    pub gd_choice: GdChoice,
    /// Waviness w of each ISO segment, drawn uniformly in (lo, hi) (default (2, 2): ISO's
    /// simplified spectrum). Drawn from its own generator, so the other choices do not move.
    pub waviness_range: (f64, f64),
    /// Short events (potholes 2–6 cm deep and 0.3–1 m long, speed bumps, expansion joints) per
    /// km of road, laid at random places over the ISO pieces (default 0).
    pub events_per_km: f64,
}

/// Most short events per km of road a scenario lays.
pub const MAX_EVENTS_PER_KM: f64 = 1000.0;

impl ScenarioOptions {
    /// Checks the waviness range (inside [`WAVINESS_RANGE`], low end first) and the event rate
    /// (0 ..= [`MAX_EVENTS_PER_KM`]).
    pub fn validate(&self) -> Result<()> {
        let (lo, hi) = self.waviness_range;
        let (w_min, w_max) = WAVINESS_RANGE;
        check_range("waviness_range.0", lo, w_min, w_max, "1 .. 3.5")?;
        check_range("waviness_range.1", hi, lo, w_max, "waviness_range.0 .. 3.5")?;
        check_range(
            "events_per_km",
            self.events_per_km,
            0.0,
            MAX_EVENTS_PER_KM,
            "0 .. 1000 per km",
        )?;
        Ok(())
    }
}

impl Default for ScenarioOptions {
    fn default() -> Self {
        ScenarioOptions {
            gd_choice: GdChoice::GeometricMean,
            waviness_range: (2.0, 2.0),
            events_per_km: 0.0,
        }
    }
}

/// A random short event starting at `at_m` (full-size m): half potholes (2–6 cm deep,
/// 0.3–1 m long), a quarter speed bumps (5–8 cm high, 0.5–4 m long), a quarter expansion
/// joints (1–2 cm deep, 5–10 cm long).
pub fn random_feature(rng: &mut Rng, at_m: f64) -> RoadFeature {
    let u = rng.uniform();
    let (kind, length_m, height_m) = if u < 0.5 {
        (
            FeatureKind::Pothole,
            rng.uniform_range(0.3, 1.0),
            -rng.uniform_range(0.02, 0.06),
        )
    } else if u < 0.75 {
        (
            FeatureKind::Bump,
            rng.uniform_range(0.5, 4.0),
            rng.uniform_range(0.05, 0.08),
        )
    } else {
        (
            FeatureKind::Joint,
            rng.uniform_range(0.05, 0.1),
            -rng.uniform_range(0.01, 0.02),
        )
    };
    RoadFeature {
        kind,
        at_m,
        length_m,
        height_m,
    }
}

/// Builds the named scenario for `vehicle` with the default options.
pub fn build_scenario(name: &str, vehicle: &VehicleConfig, seed: u64) -> Result<ScenarioSpec> {
    build_scenario_with(name, vehicle, seed, &ScenarioOptions::default())
}

/// Builds the named scenario for `vehicle`; unknown names list the valid ones.
pub fn build_scenario_with(
    name: &str,
    vehicle: &VehicleConfig,
    seed: u64,
    opts: &ScenarioOptions,
) -> Result<ScenarioSpec> {
    vehicle.validate()?;
    opts.validate()?;
    let mut b = Builder::new(vehicle, seed, *opts);
    let v30 = 30.0 * KMH_TO_MPS;
    let nominal = b.levels.nominal;
    let (duration_s, description, road, speed, damping) = match name {
        "sine" => (
            30.0,
            "Paper test #1: temporal sine road 7 Hz, 10 cm amplitude; passive (nominal) damping"
                .to_string(),
            DriveRoadSpec {
                spatial: None,
                temporal: Some(
                    TemporalRoadSpec::Sine {
                        freq_hz: 7.0,
                        amp_m: 0.1,
                    }
                    .scaled(b.scale),
                ),
            },
            SpeedProfile::constant(v30)?,
            DampingSchedule::constant(nominal)?,
        ),
        "bumps" => {
            let d = 35.0;
            let spatial = b.bumps_road(d, v30);
            let damping = b.random_damping(d, (4.0, 10.0))?;
            (
                d,
                "Paper test #2: five 1-cos bumps on a flat road at 30 km/h; semi-active \
                 (damping level changes)"
                    .to_string(),
                DriveRoadSpec {
                    spatial: Some(spatial),
                    temporal: None,
                },
                SpeedProfile::constant(v30)?,
                damping,
            )
        }
        "damping-steps" => {
            let d = 60.0;
            let spatial = b.iso_road(vec![(IsoClass::D, v30 * d + ROAD_MARGIN_M)]);
            let l = &b.levels;
            let cycle = [l.low, l.medium, l.high];
            let steps = (0..3).map(|i| (20.0 * i as f64, cycle[i % 3])).collect();
            (
                d,
                "Paper test #3: ISO D at 30 km/h; damping low/medium/high, changed every 20 s"
                    .to_string(),
                DriveRoadSpec {
                    spatial: Some(spatial),
                    temporal: None,
                },
                SpeedProfile::constant(v30)?,
                DampingSchedule::new(steps)?,
            )
        }
        "random-iso" => {
            let d = 260.0;
            let segs = b.random_segments(&IsoClass::ALL[..6], v30 * d, (100.0, 250.0), true);
            (
                d,
                "Paper Sec. IV-B test 1: random sequence of ISO classes A-F (each at least \
                 once), 100-250 m each, 30 km/h, constant nominal damping"
                    .to_string(),
                DriveRoadSpec {
                    spatial: Some(b.iso_road(segs)),
                    temporal: None,
                },
                SpeedProfile::constant(v30)?,
                DampingSchedule::constant(nominal)?,
            )
        }
        "speed-step" => {
            let d = 75.0;
            let v80 = 80.0 * KMH_TO_MPS;
            let speed = SpeedProfile::new(vec![(0.0, v30), (45.0, v30), (45.0, v80)])?;
            let a_len = speed.distance_at(15.0);
            let d_len = speed.distance_at(d) - a_len + ROAD_MARGIN_M;
            (
                d,
                "Paper Sec. IV-B test 2: ISO A for 15 s then D; speed step 30 -> 80 km/h at \
                 45 s; constant nominal damping"
                    .to_string(),
                DriveRoadSpec {
                    spatial: Some(b.iso_road(vec![(IsoClass::A, a_len), (IsoClass::D, d_len)])),
                    temporal: None,
                },
                speed,
                DampingSchedule::constant(nominal)?,
            )
        }
        "chirp" => (
            120.0,
            "Paper Fig. 11: stepped sine 1-12 Hz, 10 s each, 5 mm amplitude; nominal damping"
                .to_string(),
            DriveRoadSpec {
                spatial: None,
                temporal: Some(
                    TemporalRoadSpec::SteppedChirp {
                        freqs_hz: (1..=12).map(f64::from).collect(),
                        step_s: 10.0,
                        amp_m: 0.005,
                    }
                    .scaled(b.scale),
                ),
            },
            SpeedProfile::constant(v30)?,
            DampingSchedule::constant(nominal)?,
        ),
        "urban" => {
            let d = 300.0;
            let speed = b.urban_speed(d)?;
            let segs = b.random_segments(
                &IsoClass::ALL[..5],
                speed.distance_at(d),
                (100.0, 250.0),
                false,
            );
            let road = b.iso_road(segs);
            let damping = b.random_damping(d, (10.0, 30.0))?;
            (
                d,
                "Urban drive: 15-60 km/h with accelerations and one full stop of 3-6 s; random \
                 ISO A-E segments of 100-250 m; damping switching among the levels"
                    .to_string(),
                DriveRoadSpec {
                    spatial: Some(road),
                    temporal: None,
                },
                speed,
                damping,
            )
        }
        "highway" => {
            let d = 300.0;
            let speed = b.highway_speed(d)?;
            let segs = b.random_segments(
                &IsoClass::ALL[..4],
                speed.distance_at(d),
                (300.0, 800.0),
                false,
            );
            (
                d,
                "Highway drive: 90-120 km/h with gentle speed changes; random ISO A-D segments \
                 of 300-800 m; constant nominal damping"
                    .to_string(),
                DriveRoadSpec {
                    spatial: Some(b.iso_road(segs)),
                    temporal: None,
                },
                speed,
                DampingSchedule::constant(nominal)?,
            )
        }
        "calibration" => {
            let d = 120.0;
            let spatial = b.iso_road(vec![(IsoClass::C, v30 * d + ROAD_MARGIN_M)]);
            let temporal = TemporalRoadSpec::Multisine {
                f_lo_hz: 0.5,
                f_hi_hz: 30.0,
                spacing_hz: 0.05,
                rms_m: 0.002,
                seed: b.aux_seed,
            }
            .scaled(b.scale);
            (
                d,
                "Identification drive: ISO C at 30 km/h plus a random-phase multisine \
                 0.5-30 Hz (0.05 Hz spacing) of 2 mm rms; nominal (medium) damping"
                    .to_string(),
                DriveRoadSpec {
                    spatial: Some(spatial),
                    temporal: Some(temporal),
                },
                SpeedProfile::constant(v30)?,
                DampingSchedule::constant(nominal)?,
            )
        }
        _ => {
            return Err(EstimatorError::UnknownName {
                kind: "scenario",
                name: name.to_string(),
                valid: SCENARIO_NAMES.join(", "),
            });
        }
    };
    let spec = ScenarioSpec {
        name: name.to_string(),
        description,
        seed,
        vehicle: vehicle.name.clone(),
        road_scale: b.scale,
        duration_s,
        road,
        speed,
        damping,
    };
    spec.validate()?;
    Ok(spec)
}

/// The vehicle's damping levels, resolved.
#[derive(Debug, Clone)]
struct Levels {
    all: Vec<f64>,
    low: f64,
    medium: f64,
    high: f64,
    nominal: f64,
}

impl Levels {
    fn of(vehicle: &VehicleConfig) -> Levels {
        let nominal = vehicle.quarter_car.c_nominal_ns_per_m;
        let mut all = vehicle.quarter_car.damping_levels_ns_per_m.clone();
        if all.is_empty() {
            all = vec![0.5 * nominal, nominal, 2.0 * nominal];
        }
        all.sort_by(f64::total_cmp);
        let low = all[0];
        let high = all[all.len() - 1];
        let medium = all
            .iter()
            .copied()
            .min_by(|a, b| (a - nominal).abs().total_cmp(&(b - nominal).abs()))
            .unwrap_or(nominal);
        Levels {
            all,
            low,
            medium,
            high,
            nominal,
        }
    }
}

/// State of one scenario build: the random generators and the vehicle's scale and levels.
struct Builder {
    scale: f64,
    rng: Rng,
    gd_rng: Rng,
    road_seed: u64,
    aux_seed: u64,
    opts: ScenarioOptions,
    levels: Levels,
}

impl Builder {
    fn new(vehicle: &VehicleConfig, seed: u64, opts: ScenarioOptions) -> Builder {
        let mut rng = Rng::new(seed);
        let road_seed = rng.next_u64();
        let aux_seed = rng.next_u64();
        let gd_rng = Rng::new(rng.next_u64());
        Builder {
            scale: vehicle.road_scale,
            rng,
            gd_rng,
            road_seed,
            aux_seed,
            opts,
            levels: Levels::of(vehicle),
        }
    }

    /// A scaled ISO road from (class, driven length) segments.
    fn iso_road(&mut self, segments: Vec<(IsoClass, f64)>) -> RoadSpec {
        // Own generators for waviness and events: default drives stay bit-identical.
        let mut w_rng = Rng::stream(self.aux_seed, 0x7761_7679);
        let (w_lo, w_hi) = self.opts.waviness_range;
        let pieces: Vec<RoadPiece> = segments
            .into_iter()
            .map(|(c, len)| {
                let p =
                    RoadPiece::iso_with(c, len / self.scale, self.opts.gd_choice, &mut self.gd_rng);
                if w_hi > w_lo {
                    p.with_waviness(w_rng.uniform_range(w_lo, w_hi))
                } else if w_lo != 2.0 {
                    p.with_waviness(w_lo)
                } else {
                    p
                }
            })
            .collect();
        let mut events = Vec::new();
        if self.opts.events_per_km > 0.0 {
            let mut e_rng = Rng::stream(self.aux_seed, 0x6576_656e);
            let total: f64 = pieces.iter().map(RoadPiece::length_m).sum();
            // Exponential gaps, at least 30 m apart and away from the road's ends.
            let mean_gap = 1000.0 / self.opts.events_per_km;
            let mut x = 20.0 + e_rng.uniform() * mean_gap;
            while x + 10.0 < total {
                events.push(random_feature(&mut e_rng, x));
                x += 30.0 - mean_gap * (1.0 - e_rng.uniform()).ln();
            }
        }
        RoadSpec::new(self.road_seed, pieces)
            .with_events(events)
            .scaled(self.scale)
    }

    /// Random (class, driven length) segments covering `total_m` plus the margin; no class
    /// twice in a row; with `cover_all`, the first segments are a shuffle of all `classes`.
    fn random_segments(
        &mut self,
        classes: &[IsoClass],
        total_m: f64,
        (lo, hi): (f64, f64),
        cover_all: bool,
    ) -> Vec<(IsoClass, f64)> {
        let mut order: Vec<IsoClass> = Vec::new();
        if cover_all {
            order = classes.to_vec();
            // Fisher–Yates.
            for i in (1..order.len()).rev() {
                let j = self.rng.below(i as u64 + 1) as usize;
                order.swap(i, j);
            }
            order.reverse(); // popped from the back below: keep the shuffled order readable
        }
        let mut out: Vec<(IsoClass, f64)> = Vec::new();
        let mut remaining = total_m;
        while remaining > 0.0 {
            let mut len = self.rng.uniform_range(lo, hi);
            if remaining - len < lo {
                len = remaining;
            }
            let prev = out.last().map(|s| s.0);
            let class = match order.pop() {
                Some(c) => c,
                None => {
                    let choices: Vec<IsoClass> = classes
                        .iter()
                        .copied()
                        .filter(|c| Some(*c) != prev)
                        .collect();
                    let pool = if choices.is_empty() {
                        classes
                    } else {
                        &choices
                    };
                    pool[self.rng.below(pool.len() as u64) as usize]
                }
            };
            out.push((class, len));
            remaining -= len;
        }
        if let Some(last) = out.last_mut() {
            last.1 += ROAD_MARGIN_M;
        }
        out
    }

    /// Five 1−cos bumps on a flat road driven at `v_mps` for `duration_s`.
    fn bumps_road(&mut self, duration_s: f64, v_mps: f64) -> RoadSpec {
        let s = self.scale;
        let mut pieces = Vec::new();
        let mut x = 0.0; // driven m
        for i in 0..5 {
            let t_bump = 4.0 + 6.0 * i as f64 + self.rng.uniform_range(-1.0, 1.0);
            let length = self.rng.uniform_range(1.5, 3.0) * s;
            let height = self.rng.uniform_range(0.03, 0.06);
            let start = t_bump * v_mps - length / 2.0;
            pieces.push(RoadPiece::Flat {
                length_m: (start - x) / s,
            });
            pieces.push(RoadPiece::Bump {
                length_m: length / s,
                height_m: height,
            });
            x = start + length;
        }
        pieces.push(RoadPiece::Flat {
            length_m: (duration_s * v_mps + ROAD_MARGIN_M - x) / s,
        });
        RoadSpec {
            // 1−cos bumps meet the flat road with zero height and slope: no fade needed.
            transition_m: 0.0,
            ..RoadSpec::new(self.road_seed, pieces).scaled(s)
        }
    }

    /// Random dwell times among the damping levels (never the same level twice in a row).
    fn random_damping(&mut self, duration_s: f64, (lo, hi): (f64, f64)) -> Result<DampingSchedule> {
        let n = self.levels.all.len() as u64;
        let mut idx = self.rng.below(n);
        let mut out = vec![(0.0, self.levels.all[idx as usize])];
        let mut t = 0.0;
        loop {
            t += self.rng.uniform_range(lo, hi);
            if t >= duration_s {
                break;
            }
            if n > 1 {
                idx = (idx + 1 + self.rng.below(n - 1)) % n;
            }
            out.push((t, self.levels.all[idx as usize]));
        }
        DampingSchedule::new(out)
    }

    /// Holds and linear ramps between random speeds in 15–60 km/h, with one 3–6 s full stop
    /// placed between 30 % and 60 % of the drive.
    fn urban_speed(&mut self, duration_s: f64) -> Result<SpeedProfile> {
        let (vmin, vmax) = (15.0 * KMH_TO_MPS, 60.0 * KMH_TO_MPS);
        let r = &mut self.rng;
        let mut v = r.uniform_range(vmin, vmax);
        let mut t = 0.0;
        let mut pts = vec![(0.0, v)];
        let stop_at = r.uniform_range(0.3, 0.6) * duration_s;
        let mut stopped = false;
        while t < duration_s {
            t += r.uniform_range(4.0, 15.0);
            pts.push((t, v));
            if !stopped && t >= stop_at {
                t += v / r.uniform_range(1.0, 2.0);
                pts.push((t, 0.0));
                t += r.uniform_range(3.0, 6.0);
                pts.push((t, 0.0));
                stopped = true;
                v = 0.0;
            }
            let target = r.uniform_range(vmin, vmax);
            t += (target - v).abs() / r.uniform_range(0.8, 2.0);
            pts.push((t, target));
            v = target;
        }
        SpeedProfile::new(pts)
    }

    /// Holds and gentle ramps between random speeds in 90–120 km/h.
    fn highway_speed(&mut self, duration_s: f64) -> Result<SpeedProfile> {
        let (vmin, vmax) = (90.0 * KMH_TO_MPS, 120.0 * KMH_TO_MPS);
        let r = &mut self.rng;
        let mut v = r.uniform_range(vmin, vmax);
        let mut t = 0.0;
        let mut pts = vec![(0.0, v)];
        while t < duration_s {
            t += r.uniform_range(10.0, 40.0);
            pts.push((t, v));
            let target = r.uniform_range(vmin, vmax);
            t += (target - v).abs() / r.uniform_range(0.3, 0.8);
            pts.push((t, target));
            v = target;
        }
        SpeedProfile::new(pts)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::sim::quarter_car::{SimulationOptions, simulate};
    use crate::vehicle::PRESET_NAMES;

    fn sedan() -> VehicleConfig {
        VehicleConfig::preset("sedan").unwrap()
    }

    #[test]
    fn every_scenario_builds_for_every_preset() {
        for v in PRESET_NAMES {
            let veh = VehicleConfig::preset(v).unwrap();
            for name in SCENARIO_NAMES {
                let spec = build_scenario(name, &veh, 7).unwrap();
                spec.validate().unwrap();
                assert_eq!(spec.name, *name);
                if let Some(r) = &spec.road.spatial {
                    assert_eq!(r.height_scale, veh.road_scale);
                    assert_eq!(r.length_scale, veh.road_scale);
                    // The road covers the whole drive.
                    assert!(r.length_m() >= spec.speed.distance_at(spec.duration_s) + 5.0);
                }
            }
        }
        let err = build_scenario("T9", &sedan(), 1).unwrap_err();
        match &err {
            EstimatorError::UnknownName { kind, valid, .. } => {
                assert_eq!(*kind, "scenario");
                for n in SCENARIO_NAMES {
                    assert!(valid.contains(n), "{valid}");
                }
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn every_scenario_simulates_to_finite_drives() {
        let veh = sedan();
        for name in SCENARIO_NAMES {
            let spec = build_scenario(name, &veh, 3).unwrap();
            let d = simulate(&spec, &veh.quarter_car, &SimulationOptions::default(), None).unwrap();
            assert_eq!(
                d.samples.len(),
                (spec.duration_s * 200.0) as usize + 1,
                "{name}"
            );
            assert!(d.samples.iter().all(|s| s.m.is_complete()), "{name}");
            assert!(d.has_road_truth());
        }
    }

    #[test]
    fn same_seed_same_drive_different_seed_different_drive() {
        let veh = sedan();
        let opts = SimulationOptions::noisy(crate::vehicle::SensorNoise::REALISTIC, 5);
        for name in ["random-iso", "urban"] {
            let a = build_scenario(name, &veh, 11).unwrap();
            let b = build_scenario(name, &veh, 11).unwrap();
            let c = build_scenario(name, &veh, 12).unwrap();
            assert_eq!(a, b);
            assert_ne!(a, c);
            let da = simulate(&a, &veh.quarter_car, &opts, None).unwrap();
            let db = simulate(&b, &veh.quarter_car, &opts, None).unwrap();
            let dc = simulate(&c, &veh.quarter_car, &opts, None).unwrap();
            // Bit-identical, compared through the bits (PartialEq on f64 would hide -0/NaN).
            let bits = |d: &crate::drive::Drive| -> Vec<u64> {
                d.samples
                    .iter()
                    .flat_map(|s| {
                        [
                            s.m.z_s_m,
                            s.m.zdd_us_mps2,
                            s.m.f_damper_n,
                            s.z_r_true_m.unwrap(),
                        ]
                    })
                    .map(f64::to_bits)
                    .collect()
            };
            assert_eq!(bits(&da), bits(&db), "{name}");
            assert_eq!(da.samples, db.samples);
            assert_ne!(bits(&da), bits(&dc), "{name}");
        }
    }

    #[test]
    fn bad_road_options_are_refused_naming_the_field() {
        let bad = [
            ("waviness_range.0", (0.5, 2.0), 0.0),
            ("waviness_range.1", (2.4, 1.6), 0.0),
            ("waviness_range.1", (2.0, 4.0), 0.0),
            ("events_per_km", (2.0, 2.0), f64::NAN),
            ("events_per_km", (2.0, 2.0), 5000.0),
        ];
        for (field, waviness_range, events_per_km) in bad {
            let opts = ScenarioOptions {
                waviness_range,
                events_per_km,
                ..ScenarioOptions::default()
            };
            let err = build_scenario_with("urban", &sedan(), 1, &opts).unwrap_err();
            assert!(err.to_string().contains(field), "{field}: {err}");
        }
        let fine = ScenarioOptions {
            waviness_range: (1.6, 2.4),
            events_per_km: 10.0,
            ..ScenarioOptions::default()
        };
        assert!(build_scenario_with("urban", &sedan(), 1, &fine).is_ok());
    }

    #[test]
    fn random_iso_has_the_paper_structure() {
        let spec = build_scenario("random-iso", &sedan(), 44).unwrap();
        let road = spec.road.spatial.as_ref().unwrap();
        let classes: Vec<IsoClass> = road.pieces.iter().filter_map(RoadPiece::class).collect();
        for &c in &IsoClass::ALL[..6] {
            assert!(classes.contains(&c), "{c} missing in {classes:?}");
        }
        assert!(classes.windows(2).all(|w| w[0] != w[1]));
        let n = road.pieces.len();
        for (i, p) in road.pieces.iter().enumerate() {
            let len = p.length_m();
            if i + 1 < n {
                assert!((100.0..=250.0).contains(&len), "{len}");
            }
            let RoadPiece::Iso {
                class, gd_n0_m3, ..
            } = p
            else {
                panic!()
            };
            assert_eq!(*gd_n0_m3, class.gd_geometric_mean_m3());
        }
        assert!((road.length_m() - 260.0 * 30.0 / 3.6 - ROAD_MARGIN_M).abs() < 1e-6);
        assert_eq!(spec.damping.levels().len(), 1);
        // Log-uniform option: same structure, Gd drawn inside the classes.
        let lu = build_scenario_with(
            "random-iso",
            &sedan(),
            44,
            &ScenarioOptions {
                gd_choice: GdChoice::LogUniform,
                ..ScenarioOptions::default()
            },
        )
        .unwrap();
        let lroad = lu.road.spatial.as_ref().unwrap();
        assert_eq!(lroad.pieces.len(), n);
        for (p, q) in road.pieces.iter().zip(&lroad.pieces) {
            assert_eq!(p.class(), q.class());
            assert_eq!(p.length_m(), q.length_m());
            assert_ne!(p, q);
        }
    }

    #[test]
    fn speed_step_and_urban_truth() {
        let veh = sedan();
        let spec = build_scenario("speed-step", &veh, 1).unwrap();
        let d = simulate(&spec, &veh.quarter_car, &SimulationOptions::default(), None).unwrap();
        let at = |t: f64| d.samples[(t * 200.0).round() as usize];
        assert_eq!(at(14.9).class_true, Some(IsoClass::A));
        assert_eq!(at(15.1).class_true, Some(IsoClass::D));
        assert!((at(44.99).m.v_mps - 30.0 / 3.6).abs() < 1e-12);
        assert!((at(45.0).m.v_mps - 80.0 / 3.6).abs() < 1e-12);
        assert_eq!(at(75.0).class_true, Some(IsoClass::D));

        let spec = build_scenario("urban", &veh, 9).unwrap();
        let d = simulate(&spec, &veh.quarter_car, &SimulationOptions::default(), None).unwrap();
        let stopped: Vec<&crate::drive::DriveSample> =
            d.samples.iter().filter(|s| s.m.v_mps == 0.0).collect();
        assert!(
            stopped.len() >= 3 * 200,
            "stop of {} samples",
            stopped.len()
        );
        assert!(stopped.iter().all(|s| s.class_true.is_none()));
        let moving = d
            .samples
            .iter()
            .filter(|s| s.m.v_mps >= 15.0 / 3.6 - 1e-9)
            .count();
        assert!(moving > d.samples.len() / 2);
        assert!(
            d.samples
                .iter()
                .all(|s| s.m.v_mps <= 60.0 / 3.6 + 1e-9 && s.m.v_mps >= 0.0)
        );
        assert!(spec.damping.levels().len() >= 3);
        let classes: std::collections::BTreeSet<IsoClass> =
            d.samples.iter().filter_map(|s| s.class_true).collect();
        assert!(classes.len() >= 3 && classes.iter().all(|c| *c <= IsoClass::E));
    }

    #[test]
    fn scale_model_keeps_the_timing_and_scales_heights() {
        let full = build_scenario("speed-step", &sedan(), 2).unwrap();
        let rig =
            build_scenario("speed-step", &VehicleConfig::preset("inove").unwrap(), 2).unwrap();
        let fr = full.road.spatial.as_ref().unwrap();
        let rr = rig.road.spatial.as_ref().unwrap();
        // Same driven lengths (same timing), full-size lengths ×5.
        assert!((fr.length_m() - rr.length_m()).abs() < 1e-9);
        assert!((rr.pieces[0].length_m() / fr.pieces[0].length_m() - 5.0).abs() < 1e-12);
        let sine = build_scenario("sine", &VehicleConfig::preset("inove").unwrap(), 2).unwrap();
        match sine.road.temporal {
            Some(TemporalRoadSpec::Sine { amp_m, .. }) => assert!((amp_m - 0.02).abs() < 1e-15),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn damping_levels_fall_back_to_nominal_multiples() {
        let mut veh = sedan();
        veh.quarter_car.damping_levels_ns_per_m.clear();
        let spec = build_scenario("damping-steps", &veh, 1).unwrap();
        let levels: Vec<f64> = spec.damping.levels().iter().map(|l| l.1).collect();
        assert_eq!(levels, vec![750.0, 1500.0, 3000.0]);
        let spec = build_scenario("damping-steps", &sedan(), 1).unwrap();
        assert_eq!(
            spec.damping.levels(),
            &[(0.0, 800.0), (20.0, 1500.0), (40.0, 3000.0)]
        );
    }

    /// Release-mode timing of the paper's longest drive (run with `--ignored --nocapture`).
    #[test]
    #[ignore = "a timing printout, not a check: cargo test --release -p roadprof-estimator timing_random_iso -- --ignored --nocapture"]
    fn timing_random_iso() {
        let veh = sedan();
        let spec = build_scenario("random-iso", &veh, 44).unwrap();
        let t0 = std::time::Instant::now();
        let d = simulate(&spec, &veh.quarter_car, &SimulationOptions::default(), None).unwrap();
        eprintln!(
            "random-iso: {} samples in {:.3} s",
            d.samples.len(),
            t0.elapsed().as_secs_f64()
        );
        for name in ["urban", "highway"] {
            let spec = build_scenario(name, &veh, 44).unwrap();
            let t0 = std::time::Instant::now();
            let d = simulate(&spec, &veh.quarter_car, &SimulationOptions::default(), None).unwrap();
            eprintln!(
                "{name}: {} samples in {:.3} s",
                d.samples.len(),
                t0.elapsed().as_secs_f64()
            );
        }
    }
}
