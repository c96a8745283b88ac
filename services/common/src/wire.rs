//! Conversions between the wire messages of `roadprof-proto` and the estimator core's types,
//! written once for every process (the wire crate knows nothing of the estimator).
//!
//! The rules are the wire's (see `roadprof-proto`): no NaN or infinity crosses a process
//! boundary — a missing or out-of-range channel travels as 0 with its bit set, and comes back
//! as the core's own "missing" marker (NaN); every f64 of an estimate or a state is the core's
//! value bit for bit, so a service rebuilds exactly what the offline pipeline would have passed.

use roadprof_estimator::IsoClass;
use roadprof_estimator::classify::RoadSegment;
use roadprof_estimator::drive::{DriveSample, Measurement};
use roadprof_estimator::pipeline::{
    AlignedRoad, Estimate, FeatureKind, RoadEvent, RoadOutput, Roughness,
};
use roadprof_proto::{
    ChannelLimits, Corner, CornerSample, EventKind, RoadEstimate, RoadState, SegmentRecord,
    WireClass, channel, class_from_wire, class_to_wire, estimate_flags, event_kind, sample_flags,
    segment_flags,
};

/// The wire form of a class.
pub fn wire_class(c: IsoClass) -> WireClass {
    match c {
        IsoClass::A => WireClass::A,
        IsoClass::B => WireClass::B,
        IsoClass::C => WireClass::C,
        IsoClass::D => WireClass::D,
        IsoClass::E => WireClass::E,
        IsoClass::F => WireClass::F,
        IsoClass::G => WireClass::G,
        IsoClass::H => WireClass::H,
    }
}

/// The core's class of a wire class.
pub fn iso_class(c: WireClass) -> IsoClass {
    match c {
        WireClass::A => IsoClass::A,
        WireClass::B => IsoClass::B,
        WireClass::C => IsoClass::C,
        WireClass::D => IsoClass::D,
        WireClass::E => IsoClass::E,
        WireClass::F => IsoClass::F,
        WireClass::G => IsoClass::G,
        WireClass::H => IsoClass::H,
    }
}

/// The wire form of a road feature's kind.
pub fn event_kind_of(k: FeatureKind) -> EventKind {
    match k {
        FeatureKind::Pothole => EventKind::Pothole,
        FeatureKind::Bump => EventKind::Bump,
        FeatureKind::Joint => EventKind::Joint,
    }
}

/// The core's feature kind of a wire event kind.
pub fn feature_kind(k: EventKind) -> FeatureKind {
    match k {
        EventKind::Pothole => FeatureKind::Pothole,
        EventKind::Bump => FeatureKind::Bump,
        EventKind::Joint => FeatureKind::Joint,
    }
}

/// The decided class of a state, as the core's class.
pub fn state_class(s: &RoadState) -> Option<IsoClass> {
    s.class().map(iso_class)
}

/// `value` if finite and |value| ≤ `max` (and ≥ 0 when `non_negative`), else (0, bit).
fn checked(value: f64, max: f64, non_negative: bool, bit: u16) -> (f64, u16) {
    let ok = value.is_finite() && value.abs() <= max && (!non_negative || value >= 0.0);
    if ok { (value, 0) } else { (0.0, bit) }
}

/// The wire form of a drive sample of `corner`: every channel checked against `limits`, bad ones sent
/// as 0 with their bit set. `seq` and `t_ns` are left for the publisher to fill.
pub fn corner_sample(corner: Corner, s: &DriveSample, limits: &ChannelLimits) -> CornerSample {
    let m = &s.m;
    let mut invalid = 0u16;
    let mut take = |v: f64, max: f64, nonneg: bool, bit: u16| {
        let (x, b) = checked(v, max, nonneg, bit);
        invalid |= b;
        x
    };
    let v_mps = take(m.v_mps, limits.v_max_mps, true, channel::V);
    let z_s_m = take(m.z_s_m, limits.position_max_m, false, channel::Z_S);
    let z_us_m = take(m.z_us_m, limits.position_max_m, false, channel::Z_US);
    let z_def_m = take(m.z_def_m, limits.position_max_m, false, channel::Z_DEF);
    let zdd_s_mps2 = take(m.zdd_s_mps2, limits.accel_max_mps2, false, channel::ZDD_S);
    let zdd_us_mps2 = take(m.zdd_us_mps2, limits.accel_max_mps2, false, channel::ZDD_US);
    let f_damper_n = take(m.f_damper_n, limits.force_max_n, false, channel::F_DAMPER);
    let mut flags = 0u8;
    let z_r_true_m = match s.z_r_true_m {
        Some(z) if z.is_finite() => {
            flags |= sample_flags::HAS_TRUTH;
            z
        }
        Some(_) => {
            flags |= sample_flags::HAS_TRUTH | sample_flags::TRUTH_INVALID;
            0.0
        }
        None => 0.0,
    };
    CornerSample {
        t_s: if m.t_s.is_finite() { m.t_s } else { 0.0 },
        v_mps,
        z_s_m,
        z_us_m,
        z_def_m,
        zdd_s_mps2,
        zdd_us_mps2,
        f_damper_n,
        z_r_true_m,
        invalid,
        corner: corner as u8,
        class_true: class_to_wire(s.class_true.map(wire_class)),
        flags,
        ..CornerSample::default()
    }
}

/// The measurement the estimator core sees: flagged channels become NaN, the core's
/// marker of a missing channel (exactly what offline replay passes for a NaN cell).
pub fn measurement(s: &CornerSample) -> Measurement {
    let f = |v: f64, bit: u16| if s.invalid & bit != 0 { f64::NAN } else { v };
    Measurement {
        t_s: s.t_s,
        v_mps: f(s.v_mps, channel::V),
        z_s_m: f(s.z_s_m, channel::Z_S),
        z_us_m: f(s.z_us_m, channel::Z_US),
        z_def_m: f(s.z_def_m, channel::Z_DEF),
        zdd_s_mps2: f(s.zdd_s_mps2, channel::ZDD_S),
        zdd_us_mps2: f(s.zdd_us_mps2, channel::ZDD_US),
        f_damper_n: f(s.f_damper_n, channel::F_DAMPER),
    }
}

/// The drive sample (measurement plus truth where present).
pub fn drive_sample(s: &CornerSample) -> DriveSample {
    let truth =
        s.flags & sample_flags::HAS_TRUTH != 0 && s.flags & sample_flags::TRUTH_INVALID == 0;
    DriveSample {
        m: measurement(s),
        z_r_true_m: truth.then_some(s.z_r_true_m),
        class_true: class_from_wire(s.class_true).ok().flatten().map(iso_class),
    }
}

/// Wire form of an aligned observer output (`seq`, `t_ns` left for the publisher).
pub fn road_estimate(corner: Corner, a: &AlignedRoad, source_t_ns: u64) -> RoadEstimate {
    let mut flags = 0u8;
    if a.road.valid {
        flags |= estimate_flags::VALID;
    }
    let v_mps = if a.v_mps.is_finite() {
        a.v_mps
    } else {
        flags |= estimate_flags::V_MISSING;
        0.0
    };
    let z_r_hat_m = if a.road.z_r_hat_m.is_finite() {
        a.road.z_r_hat_m
    } else {
        flags = (flags | estimate_flags::SANITISED) & !estimate_flags::VALID;
        0.0
    };
    // The core never gives a non-finite mass or stiffness; a corrupt one is sent as "none" (0).
    let none_unless_finite = |v: f64| if v.is_finite() { v } else { 0.0 };
    RoadEstimate {
        source_t_ns,
        t_s: a.t_s,
        v_mps,
        z_r_hat_m,
        m_s_kg: none_unless_finite(a.m_s_kg),
        m_us_kg: none_unless_finite(a.m_us_kg),
        k_t_n_per_m: none_unless_finite(a.k_t_n_per_m),
        body_accel_bias_mps2: none_unless_finite(a.body_accel_bias_mps2),
        adaptation_resets: a.adaptation_resets,
        wheel_refits: a.wheel_refits,
        wheel_refit_resets: a.wheel_refit_resets,
        moving_stops: a.moving_stops,
        corner: corner as u8,
        flags,
        ..RoadEstimate::default()
    }
}

/// The speed (NaN where the flags say it was missing) and the road output of an estimate or a
/// state on the wire.
fn speed_and_road(flags: u8, v_mps: f64, z_r_hat_m: f64) -> (f64, RoadOutput) {
    let v_mps = if flags & estimate_flags::V_MISSING != 0 {
        f64::NAN
    } else {
        v_mps
    };
    let valid = flags & estimate_flags::VALID != 0;
    (v_mps, RoadOutput { z_r_hat_m, valid })
}

/// The [`AlignedRoad`] the offline pipeline would pass to its classifier stage.
pub fn aligned_road(e: &RoadEstimate) -> AlignedRoad {
    let (v_mps, road) = speed_and_road(e.flags, e.v_mps, e.z_r_hat_m);
    AlignedRoad {
        t_s: e.t_s,
        v_mps,
        road,
        m_s_kg: e.m_s_kg,
        m_us_kg: e.m_us_kg,
        k_t_n_per_m: e.k_t_n_per_m,
        body_accel_bias_mps2: e.body_accel_bias_mps2,
        adaptation_resets: e.adaptation_resets,
        wheel_refits: e.wheel_refits,
        wheel_refit_resets: e.wheel_refit_resets,
        moving_stops: e.moving_stops,
    }
}

/// Wire form of a core estimate (`seq`, `t_ns` left for the publisher).
pub fn road_state(corner: Corner, e: &Estimate, distance_m: f64, source_t_ns: u64) -> RoadState {
    let mut flags = 0u8;
    if e.road.valid {
        flags |= estimate_flags::VALID;
    }
    let mut fin = |v: f64| {
        if v.is_finite() {
            v
        } else {
            flags |= estimate_flags::SANITISED;
            0.0
        }
    };
    let r = &e.roughness;
    let z_r_hat_m = fin(e.road.z_r_hat_m);
    let freq_hz = fin(r.freq_hz);
    let amplitude_m = fin(r.amplitude_m);
    let psd_m2_per_hz = fin(r.psd_m2_per_hz);
    let gd_n0_m3 = fin(r.gd_n0_m3);
    let waviness = fin(r.waviness);
    let distance_m = fin(distance_m);
    let m_s_kg = fin(e.m_s_kg);
    let m_us_kg = fin(e.m_us_kg);
    let k_t_n_per_m = fin(e.k_t_n_per_m);
    let body_accel_bias_mps2 = fin(e.body_accel_bias_mps2);
    let (mut kind, mut depth, mut length, mut at) = (event_kind::NONE, 0.0, 0.0, 0.0);
    if let Some(ev) = &r.event {
        kind = event_kind_of(ev.kind).code();
        depth = fin(ev.height_m);
        length = fin(ev.length_m);
        at = fin(ev.distance_m);
    }
    if kind != event_kind::NONE {
        flags |= estimate_flags::EVENT;
    }
    let v_mps = if e.v_mps.is_finite() {
        e.v_mps
    } else {
        flags |= estimate_flags::V_MISSING;
        0.0
    };
    if flags & estimate_flags::SANITISED != 0 {
        flags &= !estimate_flags::VALID;
    }
    RoadState {
        source_t_ns,
        t_s: e.t_s,
        v_mps,
        distance_m,
        z_r_hat_m,
        freq_hz,
        amplitude_m,
        psd_m2_per_hz,
        gd_n0_m3,
        waviness,
        event_depth_m: depth,
        event_length_m: length,
        event_distance_m: at,
        m_s_kg,
        m_us_kg,
        k_t_n_per_m,
        body_accel_bias_mps2,
        adaptation_resets: e.adaptation_resets,
        wheel_refits: e.wheel_refits,
        wheel_refit_resets: e.wheel_refit_resets,
        moving_stops: e.moving_stops,
        corner: corner as u8,
        class: class_to_wire(r.class.map(wire_class)),
        flags,
        event_kind: kind,
        ..RoadState::default()
    }
}

/// The core's [`Estimate`] this state carries (the estimate-CSV row of `roadprof replay`).
pub fn estimate(s: &RoadState) -> Estimate {
    let (v_mps, road) = speed_and_road(s.flags, s.v_mps, s.z_r_hat_m);
    Estimate {
        t_s: s.t_s,
        v_mps,
        road,
        roughness: Roughness {
            freq_hz: s.freq_hz,
            amplitude_m: s.amplitude_m,
            psd_m2_per_hz: s.psd_m2_per_hz,
            gd_n0_m3: s.gd_n0_m3,
            class: s.class().map(iso_class),
            waviness: s.waviness,
            event: road_event(s),
        },
        m_s_kg: s.m_s_kg,
        m_us_kg: s.m_us_kg,
        k_t_n_per_m: s.k_t_n_per_m,
        body_accel_bias_mps2: s.body_accel_bias_mps2,
        adaptation_resets: s.adaptation_resets,
        wheel_refits: s.wheel_refits,
        wheel_refit_resets: s.wheel_refit_resets,
        moving_stops: s.moving_stops,
    }
}

/// Where a segment of road lies: its midpoint and its two ends, (lat, lon) in degrees, each
/// when the drive has position fixes there.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SegmentPlace {
    /// The midpoint.
    pub mid: Option<(f64, f64)>,
    /// The start.
    pub start: Option<(f64, f64)>,
    /// The end.
    pub end: Option<(f64, f64)>,
}

/// The position when both coordinates are finite.
fn finite_position(p: Option<(f64, f64)>) -> Option<(f64, f64)> {
    p.filter(|(lat, lon)| lat.is_finite() && lon.is_finite())
}

/// The wire form of a corner's road segment at `place`. Unknown or non-finite numbers travel
/// as 0 without their [`segment_flags`] bit (the ends only as a pair).
pub fn segment_record(corner: Corner, s: &RoadSegment, place: SegmentPlace) -> SegmentRecord {
    let mut flags = 0u8;
    let mut known = |flag: u8, x: f64| {
        if x.is_finite() {
            flags |= flag;
            x
        } else {
            0.0
        }
    };
    let gd_n0_m3 = known(segment_flags::GD, s.gd_n0_m3);
    let waviness = known(segment_flags::WAVINESS, s.waviness);
    let iri_m_per_km = known(segment_flags::IRI, s.iri_m_per_km);
    let (lat_deg, lon_deg) = match finite_position(place.mid) {
        Some(p) => {
            flags |= segment_flags::POSITION;
            p
        }
        None => (0.0, 0.0),
    };
    let ((start_lat_deg, start_lon_deg), (end_lat_deg, end_lon_deg)) =
        match finite_position(place.start).zip(finite_position(place.end)) {
            Some(ends) => {
                flags |= segment_flags::ENDS;
                ends
            }
            None => ((0.0, 0.0), (0.0, 0.0)),
        };
    if s.class.is_some() {
        flags |= segment_flags::CLASS;
    }
    let finite = |x: f64| if x.is_finite() { x } else { 0.0 };
    SegmentRecord {
        seq: s.index,
        samples: s.samples,
        start_m: finite(s.start_m),
        end_m: finite(s.end_m),
        t_start_s: finite(s.t_start_s),
        t_end_s: finite(s.t_end_s),
        gd_n0_m3,
        waviness,
        iri_m_per_km,
        lat_deg,
        lon_deg,
        start_lat_deg,
        start_lon_deg,
        end_lat_deg,
        end_lon_deg,
        events: s.events,
        corner: corner as u8,
        class: class_to_wire(s.class.map(wire_class)),
        flags,
        ..SegmentRecord::default()
    }
}

/// The core's road segment of a wire segment (unknown fields NaN) and where it lies.
pub fn road_segment(r: &SegmentRecord) -> (RoadSegment, SegmentPlace) {
    let nan = |flag: u8, x: f64| r.field(flag, x).unwrap_or(f64::NAN);
    let segment = RoadSegment {
        index: r.seq,
        start_m: r.start_m,
        end_m: r.end_m,
        t_start_s: r.t_start_s,
        t_end_s: r.t_end_s,
        class: r.class().map(iso_class),
        gd_n0_m3: nan(segment_flags::GD, r.gd_n0_m3),
        waviness: nan(segment_flags::WAVINESS, r.waviness),
        iri_m_per_km: nan(segment_flags::IRI, r.iri_m_per_km),
        events: r.events,
        samples: r.samples,
    };
    let ends = r.flags & segment_flags::ENDS != 0;
    let place = SegmentPlace {
        mid: (r.flags & segment_flags::POSITION != 0).then_some((r.lat_deg, r.lon_deg)),
        start: ends.then_some((r.start_lat_deg, r.start_lon_deg)),
        end: ends.then_some((r.end_lat_deg, r.end_lon_deg)),
    };
    (segment, place)
}

/// The short event reported on this sample, if any.
pub fn road_event(s: &RoadState) -> Option<RoadEvent> {
    let kind = feature_kind(s.event_kind()?);
    Some(RoadEvent {
        kind,
        height_m: s.event_depth_m,
        length_m: s.event_length_m,
        distance_m: s.event_distance_m,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use roadprof_proto::CLASS_NONE;

    fn sample(v: f64, z_def: f64) -> DriveSample {
        DriveSample {
            m: Measurement {
                t_s: 1.25,
                v_mps: v,
                z_s_m: 0.01,
                z_us_m: -0.002,
                z_def_m: z_def,
                zdd_s_mps2: 0.5,
                zdd_us_mps2: -3.0,
                f_damper_n: 120.0,
            },
            z_r_true_m: Some(0.003),
            class_true: Some(IsoClass::C),
        }
    }

    #[test]
    fn bad_channels_are_flagged_and_never_sent_as_nan() {
        let lim = ChannelLimits::DEFAULT;
        let good = corner_sample(Corner::RL, &sample(8.0, 0.012), &lim);
        assert_eq!(good.invalid, 0);
        assert_eq!(good.corner, 2);
        assert_eq!(good.class_true, 2);
        assert_eq!(drive_sample(&good), sample(8.0, 0.012));

        for (v, z, bits) in [
            (f64::NAN, 0.0, channel::V),
            (8.0, f64::INFINITY, channel::Z_DEF),
            (-1.0, 5.0, channel::V | channel::Z_DEF),
        ] {
            let s = corner_sample(Corner::FL, &sample(v, z), &lim);
            assert_eq!(s.invalid, bits);
            let fields = [
                s.t_s,
                s.v_mps,
                s.z_s_m,
                s.z_us_m,
                s.z_def_m,
                s.zdd_s_mps2,
                s.zdd_us_mps2,
                s.f_damper_n,
                s.z_r_true_m,
            ];
            assert!(fields.iter().all(|x| x.is_finite()));
            // Back to the core: flagged channels are missing again.
            let m = measurement(&s);
            assert!(!m.is_complete());
            assert_eq!(m.v_mps.is_nan(), bits & channel::V != 0);
            assert_eq!(m.z_def_m.is_nan(), bits & channel::Z_DEF != 0);
        }
    }

    #[test]
    fn estimates_and_states_round_trip_bit_exactly() {
        let a = AlignedRoad {
            t_s: 0.1 + 0.2,
            v_mps: 8.333333333333334,
            road: RoadOutput {
                z_r_hat_m: -1.2345678901234567e-3,
                valid: true,
            },
            m_s_kg: 412.3456789,
            m_us_kg: 41.23456789,
            k_t_n_per_m: 203_456.789,
            body_accel_bias_mps2: -0.098_765_432_1,
            adaptation_resets: 3,
            wheel_refits: 5,
            wheel_refit_resets: 1,
            moving_stops: 2,
        };
        let w = road_estimate(Corner::FR, &a, 42);
        assert_eq!(aligned_road(&w), a);
        assert_eq!(w.source_t_ns, 42);
        let missing_v = AlignedRoad {
            v_mps: f64::NAN,
            ..a
        };
        let w = road_estimate(Corner::FR, &missing_v, 0);
        assert_eq!(w.v_mps, 0.0);
        assert!(aligned_road(&w).v_mps.is_nan());

        let e = Estimate {
            t_s: a.t_s,
            v_mps: a.v_mps,
            road: a.road,
            roughness: Roughness {
                freq_hz: 3.3,
                amplitude_m: 1e-3,
                psd_m2_per_hz: 2.2e-7,
                gd_n0_m3: 5.1e-5,
                class: Some(IsoClass::B),
                waviness: 2.17,
                event: None,
            },
            m_s_kg: a.m_s_kg,
            m_us_kg: a.m_us_kg,
            k_t_n_per_m: a.k_t_n_per_m,
            body_accel_bias_mps2: a.body_accel_bias_mps2,
            adaptation_resets: a.adaptation_resets,
            wheel_refits: a.wheel_refits,
            wheel_refit_resets: a.wheel_refit_resets,
            moving_stops: a.moving_stops,
        };
        let s = road_state(Corner::RR, &e, 12.5, 7);
        assert_eq!(estimate(&s), e);
        assert_eq!(s.flags & estimate_flags::EVENT, 0);
        let pothole = Estimate {
            roughness: Roughness {
                event: Some(RoadEvent {
                    kind: FeatureKind::Pothole,
                    height_m: -0.034,
                    length_m: 0.55,
                    distance_m: 12.1,
                }),
                ..e.roughness
            },
            ..e
        };
        let p = road_state(Corner::RR, &pothole, 12.5, 7);
        assert_ne!(p.flags & estimate_flags::EVENT, 0);
        assert_eq!(p.event_kind, event_kind::POTHOLE);
        assert_eq!(estimate(&p), pothole);
        assert_eq!(s.class, 1);
        assert_eq!(s.corner, 3);
        let none = road_state(
            Corner::RR,
            &Estimate {
                roughness: Roughness {
                    class: None,
                    ..e.roughness
                },
                ..e
            },
            0.0,
            0,
        );
        assert_eq!(none.class, CLASS_NONE);
        assert_eq!(state_class(&none), None);
        let json = serde_json::to_string(&s).unwrap();
        let back: RoadState = serde_json::from_str(&json).unwrap();
        assert_eq!(back, s);
        assert!(json.contains("\"gd_n0_m3\":"), "{json}");
        assert!(json.contains("\"m_s_kg\":412.3456789"), "{json}");
        assert!(json.contains("\"k_t_n_per_m\":203456.789"), "{json}");
        assert!(
            json.contains("\"body_accel_bias_mps2\":-0.0987654321"),
            "{json}"
        );
        // A corrupt stiffness is "none" on the wire, never a NaN.
        let corrupt = AlignedRoad {
            k_t_n_per_m: f64::NAN,
            ..a
        };
        assert_eq!(road_estimate(Corner::FR, &corrupt, 0).k_t_n_per_m, 0.0);
        let corrupt = AlignedRoad {
            body_accel_bias_mps2: f64::NAN,
            ..a
        };
        assert_eq!(
            road_estimate(Corner::FR, &corrupt, 0).body_accel_bias_mps2,
            0.0
        );
        let corrupt = road_state(
            Corner::RR,
            &Estimate {
                m_us_kg: f64::INFINITY,
                ..e
            },
            0.0,
            0,
        );
        assert_eq!(corrupt.m_us_kg, 0.0);
        assert_ne!(corrupt.flags & estimate_flags::SANITISED, 0);
    }

    #[test]
    fn classes_and_kinds_map_one_to_one() {
        for c in IsoClass::ALL {
            assert_eq!(wire_class(c).index(), c.index());
            assert_eq!(wire_class(c).letter(), c.letter());
            assert_eq!(iso_class(wire_class(c)), c);
        }
        for k in [FeatureKind::Pothole, FeatureKind::Bump, FeatureKind::Joint] {
            assert_eq!(feature_kind(event_kind_of(k)), k);
            assert_eq!(
                EventKind::from_code(event_kind_of(k).code()),
                Some(event_kind_of(k))
            );
        }
    }
}
