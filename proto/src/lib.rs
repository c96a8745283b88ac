//! # roadprof-proto — every cross-process contract of roadprof
//!
//! The services exchange fixed-size `#[repr(C)]` messages over iceoryx2 shared memory:
//!
//! | service name (per vehicle id `V`) | payload | publisher → subscribers |
//! |---|---|---|
//! | `roadprof/V/samples` | [`CornerSample`] (96 B) | acquisition → observer, `tap`, gateway |
//! | `roadprof/V/estimates` | [`RoadEstimate`] (104 B) | observer → classifier, `tap`, gateway |
//! | `roadprof/V/states` | [`RoadState`] (176 B) | classifier → `up`, `tap`, gateway, damper controller |
//! | `roadprof/V/preview` | [`RearPreview`] (800 B) | vehicle → damper controller, `tap` |
//! | `roadprof/V/segments` | [`SegmentRecord`] (136 B) | vehicle → gateway, `tap` |
//! | `roadprof/V/vehicle` | [`VehicleState`] (80 B) | vehicle → gateway, `up`, `tap` |
//! | `roadprof/V/positions` | [`PositionFix`] (48 B) | acquisition → vehicle, `tap` |
//! | `roadprof/V/heartbeat` | [`Heartbeat`] (176 B) | every service → `up`, gateway |
//! | `roadprof/V/settings/observer`, `…/classifier` | [`SettingsRequest`] → [`SettingsResponse`] | request-response: gateway, tools → service; one JSON change per request |
//!
//! Each data service has an iceoryx2 *event* service of the same name: a publisher notifies
//! [`EVENT_NEW_DATA`] after each send burst so that subscribers sleep in a WaitSet instead of
//! polling.
//!
//! # Wire rules
//! - Every message starts with `seq` and `t_ns`. On the per-corner streams `seq` is the
//!   acquisition's per-corner sample counter (+1 per sample, end-of-drive markers included),
//!   carried through the pipeline: an estimate or a state has the `seq` of the sample it
//!   describes, so a sample lost anywhere upstream (or held in a crashed stage) shows as the
//!   same gap downstream. `seq` going backwards means a new drive or a restarted source.
//!   Heartbeats count per publisher. `t_ns` is the publish time on the host's
//!   `CLOCK_MONOTONIC` in nanoseconds (one clock for every process on the host, so `t_ns`
//!   differences are latencies).
//! - Units are in the field names (`z_def_m`, `zdd_s_mps2`, `v_mps`, `gd_n0_m3`).
//! - No NaN or infinity ever crosses a process boundary: a missing or out-of-range channel is
//!   sent as `0.0` with its bit set in the message's `invalid` mask / a cleared `VALID` flag.
//!   The receiving service turns a flagged channel back into the estimator core's own
//!   "missing" marker (a non-finite value in its `Measurement`), so the services run the core
//!   on exactly the values offline replay gives it.
//! - Enumerations travel as `u8` (corner, class) so that any byte pattern is a valid message;
//!   unknown values are rejected by the `TryFrom` conversions.
//! - Type names are versioned (`roadprof.CornerSample.v1`): a peer built with another layout
//!   fails to open the service instead of misreading bytes. Change a layout ⇒ bump the version.
//! - Every f64 of [`RoadEstimate`] and [`RoadState`] is the core's value bit for bit, so the
//!   classifier service rebuilds the `AlignedRoad` the offline pipeline would have passed, and
//!   `tap states` writes the same CSV bytes as `roadprof replay`.
//!
//! # QoS (defined once here; the first process to create a service fixes them)
//! History 0 on the data streams: a restarted service must not receive stale samples twice.
//! Subscriber buffers hold [`DATA_SUBSCRIBER_BUFFER`] messages, one second of 4 corners ×
//! 1 kHz, so a subscriber can be descheduled for a second without loss; when a buffer is
//! full the oldest message is dropped (safe overflow) and the publisher never waits — the
//! subscriber sees the drop as a `seq` gap and counts it.
//!
//! This crate knows nothing of the estimator: a program that only wants the wire types builds
//! no numerics. It has its own wire-level vocabulary ([`WireClass`], [`EventKind`]); the
//! conversions between these messages and the estimator core's types live with the service
//! glue (`roadprof-service`, its `wire` module), written once for every process.

pub mod zenoh;

use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};

/// Largest number of suspension corners a vehicle has.
pub const MAX_CORNERS: usize = 4;
/// Wire value of "no class" in `class` / `class_true` fields.
pub const CLASS_NONE: u8 = 0xFF;
/// Event id notified on a data service's event after new messages were sent.
pub const EVENT_NEW_DATA: usize = 1;
/// Largest event id any roadprof event service uses.
pub const EVENT_ID_MAX: usize = 7;

// ---------------------------------------------------------------------------------------------
// Corners
// ---------------------------------------------------------------------------------------------

/// A suspension corner.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[repr(u8)]
pub enum Corner {
    /// Front left.
    FL = 0,
    /// Front right.
    FR = 1,
    /// Rear left.
    RL = 2,
    /// Rear right.
    RR = 3,
}

impl Corner {
    /// Every corner, in wire order.
    pub const ALL: [Corner; MAX_CORNERS] = [Corner::FL, Corner::FR, Corner::RL, Corner::RR];

    /// Wire index (0..4).
    pub fn index(self) -> usize {
        self as usize
    }

    /// Short name (`FL`, `FR`, `RL`, `RR`).
    pub fn name(self) -> &'static str {
        match self {
            Corner::FL => "FL",
            Corner::FR => "FR",
            Corner::RL => "RL",
            Corner::RR => "RR",
        }
    }

    /// True for the rear corners.
    pub fn is_rear(self) -> bool {
        matches!(self, Corner::RL | Corner::RR)
    }

    /// Parses a short name (case-insensitive).
    pub fn from_name(name: &str) -> Option<Corner> {
        Corner::ALL
            .into_iter()
            .find(|c| c.name().eq_ignore_ascii_case(name))
    }
}

impl TryFrom<u8> for Corner {
    type Error = ProtoError;
    fn try_from(v: u8) -> Result<Corner, ProtoError> {
        Corner::ALL
            .get(usize::from(v))
            .copied()
            .ok_or(ProtoError::BadCorner(v))
    }
}

/// A wire value that does not decode.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ProtoError {
    /// Corner byte outside 0..4.
    #[error("corner {0} is not a corner (expected 0..=3)")]
    BadCorner(u8),
    /// Class byte outside 0..8 and not [`CLASS_NONE`].
    #[error("class {0} is not an ISO class index (expected 0..=7 or 255)")]
    BadClass(u8),
    /// A vehicle id that cannot be part of a service name.
    #[error("vehicle id '{0}' is invalid: use 1-32 characters of A-Z a-z 0-9 _ -")]
    BadVehicleId(String),
    /// A settings document longer than a settings message holds.
    #[error("settings document of {0} bytes; at most {SETTINGS_DOC_LEN} fit in a message")]
    DocTooLong(usize),
}

/// An ISO 8608 road class as the wire carries it: its index (A = 0 … H = 7) in a `class` byte,
/// its letter in JSON. The estimator's `IsoClass` in wire form (the service glue converts).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[repr(u8)]
pub enum WireClass {
    /// Class A (index 0).
    A,
    /// Class B.
    B,
    /// Class C.
    C,
    /// Class D.
    D,
    /// Class E.
    E,
    /// Class F.
    F,
    /// Class G.
    G,
    /// Class H (index 7).
    H,
}

impl WireClass {
    /// Every class in order A..H.
    pub const ALL: [WireClass; 8] = [
        WireClass::A,
        WireClass::B,
        WireClass::C,
        WireClass::D,
        WireClass::E,
        WireClass::F,
        WireClass::G,
        WireClass::H,
    ];

    /// 0 for A … 7 for H.
    pub fn index(self) -> usize {
        self as usize
    }

    /// The class with index `i` (0 = A), if any.
    pub fn from_index(i: usize) -> Option<WireClass> {
        Self::ALL.get(i).copied()
    }

    /// The class's letter.
    pub fn letter(self) -> char {
        (b'A' + self as u8) as char
    }
}

/// Class to its wire byte.
pub fn class_to_wire(class: Option<WireClass>) -> u8 {
    class.map_or(CLASS_NONE, |c| c.index() as u8)
}

/// Wire byte to class.
pub fn class_from_wire(v: u8) -> Result<Option<WireClass>, ProtoError> {
    if v == CLASS_NONE {
        return Ok(None);
    }
    WireClass::from_index(usize::from(v))
        .map(Some)
        .ok_or(ProtoError::BadClass(v))
}

/// What kind of short road event a state reports: an [`event_kind`] code in a [`RoadState`],
/// its name (`pothole`, `bump`, `joint`) in JSON. The estimator's `FeatureKind` in wire form.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    /// A pothole.
    Pothole,
    /// A speed bump.
    Bump,
    /// An expansion joint.
    Joint,
}

impl EventKind {
    /// Its [`event_kind`] code.
    pub fn code(self) -> u8 {
        match self {
            EventKind::Pothole => event_kind::POTHOLE,
            EventKind::Bump => event_kind::BUMP,
            EventKind::Joint => event_kind::JOINT,
        }
    }

    /// The kind of an [`event_kind`] code; `None` for `NONE` and unknown codes.
    pub fn from_code(code: u8) -> Option<EventKind> {
        match code {
            event_kind::POTHOLE => Some(EventKind::Pothole),
            event_kind::BUMP => Some(EventKind::Bump),
            event_kind::JOINT => Some(EventKind::Joint),
            _ => None,
        }
    }
}

// ---------------------------------------------------------------------------------------------
// CornerSample
// ---------------------------------------------------------------------------------------------

/// Bits of [`CornerSample::invalid`]: one per measured channel.
pub mod channel {
    /// Speed `v_mps`.
    pub const V: u16 = 1 << 0;
    /// Sprung position `z_s_m`.
    pub const Z_S: u16 = 1 << 1;
    /// Unsprung position `z_us_m`.
    pub const Z_US: u16 = 1 << 2;
    /// Deflection `z_def_m`.
    pub const Z_DEF: u16 = 1 << 3;
    /// Sprung acceleration `zdd_s_mps2`.
    pub const ZDD_S: u16 = 1 << 4;
    /// Unsprung acceleration `zdd_us_mps2`.
    pub const ZDD_US: u16 = 1 << 5;
    /// Damper force `f_damper_n`.
    pub const F_DAMPER: u16 = 1 << 6;
    /// Names in bit order.
    pub const NAMES: [&str; 7] = [
        "v_mps",
        "z_s_m",
        "z_us_m",
        "z_def_m",
        "zdd_s_mps2",
        "zdd_us_mps2",
        "f_damper_n",
    ];
}

/// Bits of [`CornerSample::flags`].
pub mod sample_flags {
    /// Not a measurement: the drive is over; downstream stages flush their look-ahead.
    pub const END_OF_DRIVE: u8 = 1 << 0;
    /// `z_r_true_m` and `class_true` carry ground truth (simulated or rig data).
    pub const HAS_TRUTH: u8 = 1 << 1;
    /// `z_r_true_m` was present but not finite: sent as 0.
    pub const TRUTH_INVALID: u8 = 1 << 2;
}

/// Physical plausibility limits of the measured channels: a finite value outside them is an
/// out-of-range channel, flagged and treated as missing like a NaN.
///
/// Generous on purpose (a sensor fault, not a rough road, should trip them).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChannelLimits {
    /// Largest speed magnitude, m/s (negative speeds are out of range).
    pub v_max_mps: f64,
    /// Largest position/deflection magnitude, m.
    pub position_max_m: f64,
    /// Largest acceleration magnitude, m/s².
    pub accel_max_mps2: f64,
    /// Largest damper force magnitude, N.
    pub force_max_n: f64,
}

impl ChannelLimits {
    /// The limits every acquisition source applies.
    pub const DEFAULT: ChannelLimits = ChannelLimits {
        v_max_mps: 120.0,
        position_max_m: 2.0,
        accel_max_mps2: 2000.0,
        force_max_n: 1e6,
    };
}

/// One sample of one corner's sensors: the drive-CSV channels, SI units.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("roadprof.CornerSample.v1")]
#[repr(C)]
pub struct CornerSample {
    /// Per-corner sample counter (+1 per message, end-of-drive markers included; from 0 at
    /// the start of each drive).
    pub seq: u64,
    /// Publish time, `CLOCK_MONOTONIC` ns.
    pub t_ns: u64,
    /// Time since the start of the drive, s.
    pub t_s: f64,
    /// Speed, m/s.
    pub v_mps: f64,
    /// Sprung-mass position, m.
    pub z_s_m: f64,
    /// Unsprung-mass position, m.
    pub z_us_m: f64,
    /// Suspension deflection, m.
    pub z_def_m: f64,
    /// Sprung-mass acceleration, m/s².
    pub zdd_s_mps2: f64,
    /// Unsprung-mass acceleration, m/s².
    pub zdd_us_mps2: f64,
    /// Damper force, N.
    pub f_damper_n: f64,
    /// True road height under the tyre, m (when `HAS_TRUTH`; else 0).
    pub z_r_true_m: f64,
    /// Missing/out-of-range channels ([`channel`] bits); such channels are sent as 0.
    pub invalid: u16,
    /// [`Corner`] as its wire index.
    pub corner: u8,
    /// True class index (0 = A … 7 = H) or [`CLASS_NONE`].
    pub class_true: u8,
    /// [`sample_flags`] bits.
    pub flags: u8,
    /// Zero.
    pub reserved: [u8; 3],
}

impl Default for CornerSample {
    fn default() -> Self {
        CornerSample {
            seq: 0,
            t_ns: 0,
            t_s: 0.0,
            v_mps: 0.0,
            z_s_m: 0.0,
            z_us_m: 0.0,
            z_def_m: 0.0,
            zdd_s_mps2: 0.0,
            zdd_us_mps2: 0.0,
            f_damper_n: 0.0,
            z_r_true_m: 0.0,
            invalid: 0,
            corner: 0,
            class_true: CLASS_NONE,
            flags: 0,
            reserved: [0; 3],
        }
    }
}

impl CornerSample {
    /// An end-of-drive marker for `corner` at drive time `t_s`.
    pub fn end_of_drive(corner: Corner, t_s: f64) -> Self {
        CornerSample {
            t_s,
            corner: corner as u8,
            flags: sample_flags::END_OF_DRIVE,
            ..CornerSample::default()
        }
    }

    /// True for an end-of-drive marker.
    pub fn is_end_of_drive(&self) -> bool {
        self.flags & sample_flags::END_OF_DRIVE != 0
    }
}

// ---------------------------------------------------------------------------------------------
// RoadEstimate
// ---------------------------------------------------------------------------------------------

/// Bits of [`RoadEstimate::flags`] and [`RoadState::flags`].
pub mod estimate_flags {
    /// The road estimate is trustworthy (the core's `RoadOutput::valid`).
    pub const VALID: u8 = 1 << 0;
    /// Not an estimate: the drive is over and every held-back output has been sent before it.
    pub const END_OF_DRIVE: u8 = 1 << 1;
    /// The sample's speed was missing: `v_mps` is sent as 0.
    pub const V_MISSING: u8 = 1 << 2;
    /// The core returned a non-finite number (never expected): sent as 0, counted.
    pub const SANITISED: u8 = 1 << 3;
    /// [`super::RoadState`] only: a short event (pothole, bump, joint) was reported on this
    /// sample; `event_*` fields describe it.
    pub const EVENT: u8 = 1 << 4;
}

/// Wire codes of [`RoadState::event_kind`].
pub mod event_kind {
    /// No event.
    pub const NONE: u8 = 0;
    /// A pothole.
    pub const POTHOLE: u8 = 1;
    /// A speed bump.
    pub const BUMP: u8 = 2;
    /// An expansion joint.
    pub const JOINT: u8 = 3;
}

/// The observer's road height for one sample of one corner, aligned to that sample.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("roadprof.RoadEstimate.v6")]
#[repr(C)]
pub struct RoadEstimate {
    /// `seq` of the [`CornerSample`] this estimate describes.
    pub seq: u64,
    /// Publish time, `CLOCK_MONOTONIC` ns.
    pub t_ns: u64,
    /// Publish time of the sample whose arrival produced this output (`t_ns` of that
    /// [`CornerSample`]): `t_ns − source_t_ns` is the observer's latency.
    pub source_t_ns: u64,
    /// Time of the sample this estimate describes, s (bit-exact from the core).
    pub t_s: f64,
    /// Speed at that sample, m/s (bit-exact; 0 with `V_MISSING` when the speed was missing).
    pub v_mps: f64,
    /// Estimated road height, m (bit-exact).
    pub z_r_hat_m: f64,
    /// Sprung mass of the observer's model, kg (the online estimate when it adapts); 0 for an
    /// observer without one (the paper's). Bit-exact.
    pub m_s_kg: f64,
    /// Unsprung mass of the observer's model, kg (the online wheel refit when it has taken
    /// over, else the calibrated value); 0 for an observer without one. Bit-exact.
    pub m_us_kg: f64,
    /// Tyre stiffness of the observer's model, N/m (as `m_us_kg`); 0 without one. Bit-exact.
    pub k_t_n_per_m: f64,
    /// The body accelerometer's bias the observer takes off the channel, m/s² (read off the
    /// stops); 0 while none is, and for an observer that does not estimate it. Bit-exact.
    pub body_accel_bias_mps2: f64,
    /// [`Corner`] wire index.
    pub corner: u8,
    /// [`estimate_flags`] bits.
    pub flags: u8,
    /// Zero.
    pub reserved: [u8; 2],
    /// Times the observer's online adaptation reset to the calibrated car so far.
    pub adaptation_resets: u32,
    /// Online wheel refits (m_us, k_t) that took over so far.
    pub wheel_refits: u32,
    /// Times a refit wheel was followed by an observer reset and the calibrated one restored.
    pub wheel_refit_resets: u32,
    /// Stops left out of the body accelerometer's bias so far because the car moved there: the
    /// speed channel read standing while the wheel's accelerometer saw a road (a speed sensor
    /// fault worth a look).
    pub moving_stops: u32,
    /// Zero.
    pub reserved_tail: [u8; 4],
}

impl Default for RoadEstimate {
    fn default() -> Self {
        RoadEstimate {
            seq: 0,
            t_ns: 0,
            source_t_ns: 0,
            t_s: 0.0,
            v_mps: 0.0,
            z_r_hat_m: 0.0,
            m_s_kg: 0.0,
            m_us_kg: 0.0,
            k_t_n_per_m: 0.0,
            body_accel_bias_mps2: 0.0,
            corner: 0,
            flags: 0,
            reserved: [0; 2],
            adaptation_resets: 0,
            wheel_refits: 0,
            wheel_refit_resets: 0,
            moving_stops: 0,
            reserved_tail: [0; 4],
        }
    }
}

impl RoadEstimate {
    /// An end-of-drive marker.
    pub fn end_of_drive(corner: Corner, t_s: f64, source_t_ns: u64) -> Self {
        RoadEstimate {
            source_t_ns,
            t_s,
            corner: corner as u8,
            flags: estimate_flags::END_OF_DRIVE,
            ..RoadEstimate::default()
        }
    }

    /// True for an end-of-drive marker.
    pub fn is_end_of_drive(&self) -> bool {
        self.flags & estimate_flags::END_OF_DRIVE != 0
    }
}

// ---------------------------------------------------------------------------------------------
// RoadState
// ---------------------------------------------------------------------------------------------

/// What roadprof knows about the road under one corner at one sample: the classifier's output,
/// every field of the core's `Estimate` plus distance and latency stamps.
///
/// Also the JSON record remote subscribers get (serde, field names as here).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[type_name("roadprof.RoadState.v6")]
#[repr(C)]
pub struct RoadState {
    /// `seq` of the [`CornerSample`] this state describes.
    pub seq: u64,
    /// Publish time, `CLOCK_MONOTONIC` ns.
    pub t_ns: u64,
    /// Acquisition publish time of the sample whose arrival produced this state: `t_ns −
    /// source_t_ns` is the end-to-end latency acquisition → classifier.
    pub source_t_ns: u64,
    /// Time of the sample this state describes, s.
    pub t_s: f64,
    /// Speed, m/s (0 with `V_MISSING` when missing).
    pub v_mps: f64,
    /// Distance travelled by this corner since the start of the drive, m (trapezoidal
    /// integral of `v_mps` over `t_s`).
    pub distance_m: f64,
    /// Estimated road height, m.
    pub z_r_hat_m: f64,
    /// Dominant road frequency (eq. 20), Hz; 0 when unknown.
    pub freq_hz: f64,
    /// Road amplitude (eqs. 21–22), m; 0 when unknown.
    pub amplitude_m: f64,
    /// Roughness PSD (eq. 23), m²/Hz; 0 when unknown.
    pub psd_m2_per_hz: f64,
    /// ISO displacement PSD at n0 = 0.1 cycles/m, m³; 0 when unknown.
    pub gd_n0_m3: f64,
    /// Fitted ISO 8608 waviness w; 0 when unknown.
    pub waviness: f64,
    /// With `EVENT`: the event's height relative to the road around it, m (negative = a hole).
    pub event_depth_m: f64,
    /// With `EVENT`: the event's length along the road, m.
    pub event_length_m: f64,
    /// With `EVENT`: the classifier's distance at the event's start, m.
    pub event_distance_m: f64,
    /// Sprung mass of the observer's model, kg (the online estimate when it adapts); 0 for an
    /// observer without one (the paper's).
    pub m_s_kg: f64,
    /// Unsprung mass of the observer's model, kg (the online wheel refit when it has taken
    /// over, else the calibrated value); 0 for an observer without one.
    pub m_us_kg: f64,
    /// Tyre stiffness of the observer's model, N/m (as `m_us_kg`); 0 without one.
    pub k_t_n_per_m: f64,
    /// The body accelerometer's bias the observer takes off the channel, m/s² (read off the
    /// stops); 0 while none is, and for an observer that does not estimate it.
    pub body_accel_bias_mps2: f64,
    /// [`Corner`] wire index.
    pub corner: u8,
    /// ISO class index (0 = A … 7 = H) or [`CLASS_NONE`] while no decision is made.
    pub class: u8,
    /// [`estimate_flags`] bits.
    pub flags: u8,
    /// [`event_kind`] code (`NONE` without `EVENT`).
    pub event_kind: u8,
    /// Times the observer's online adaptation reset to the calibrated car so far.
    pub adaptation_resets: u32,
    /// Online wheel refits (m_us, k_t) that took over so far.
    pub wheel_refits: u32,
    /// Times a refit wheel was followed by an observer reset and the calibrated one restored.
    pub wheel_refit_resets: u32,
    /// Stops left out of the body accelerometer's bias so far because the car moved there: the
    /// speed channel read standing while the wheel's accelerometer saw a road (a speed sensor
    /// fault worth a look).
    pub moving_stops: u32,
    /// Zero.
    pub reserved_tail: [u8; 4],
}

impl Default for RoadState {
    fn default() -> Self {
        RoadState {
            seq: 0,
            t_ns: 0,
            source_t_ns: 0,
            t_s: 0.0,
            v_mps: 0.0,
            distance_m: 0.0,
            z_r_hat_m: 0.0,
            freq_hz: 0.0,
            amplitude_m: 0.0,
            psd_m2_per_hz: 0.0,
            gd_n0_m3: 0.0,
            waviness: 0.0,
            event_depth_m: 0.0,
            event_length_m: 0.0,
            event_distance_m: 0.0,
            m_s_kg: 0.0,
            m_us_kg: 0.0,
            k_t_n_per_m: 0.0,
            body_accel_bias_mps2: 0.0,
            corner: 0,
            class: CLASS_NONE,
            flags: 0,
            event_kind: event_kind::NONE,
            adaptation_resets: 0,
            wheel_refits: 0,
            wheel_refit_resets: 0,
            moving_stops: 0,
            reserved_tail: [0; 4],
        }
    }
}

impl RoadState {
    /// An end-of-drive marker.
    pub fn end_of_drive(corner: Corner, t_s: f64, distance_m: f64, source_t_ns: u64) -> Self {
        RoadState {
            source_t_ns,
            t_s,
            distance_m,
            corner: corner as u8,
            flags: estimate_flags::END_OF_DRIVE,
            ..RoadState::default()
        }
    }

    /// True for an end-of-drive marker.
    pub fn is_end_of_drive(&self) -> bool {
        self.flags & estimate_flags::END_OF_DRIVE != 0
    }

    /// The decided class.
    pub fn class(&self) -> Option<WireClass> {
        class_from_wire(self.class).ok().flatten()
    }

    /// The kind of the short event reported on this sample, if any (its size is in the
    /// `event_*` fields).
    pub fn event_kind(&self) -> Option<EventKind> {
        if self.flags & estimate_flags::EVENT == 0 {
            return None;
        }
        EventKind::from_code(self.event_kind)
    }
}

// ---------------------------------------------------------------------------------------------
// Whole-car messages (the vehicle service)
// ---------------------------------------------------------------------------------------------

/// Points of a [`RearPreview`]: the next 3 m ahead of the rear wheel at [`PREVIEW_DX_M`].
pub const PREVIEW_POINTS: usize = 60;
/// Grid step of a [`RearPreview`], m.
pub const PREVIEW_DX_M: f64 = 0.05;

/// Bits of [`RearPreview::flags`].
pub mod preview_flags {
    /// The car stands (speed below the classifier's standing speed): `eta_s` is 0 and means
    /// "not while standing".
    pub const STANDING: u8 = 1 << 0;
    /// The sample's speed was missing: `v_mps` is 0, `eta_s` is 0.
    pub const V_MISSING: u8 = 1 << 1;
    /// Not a preview: the rear corner's drive is over.
    pub const END_OF_DRIVE: u8 = 1 << 2;
}

/// The road ahead of one rear wheel, from its side's front-wheel estimate on the distance axis
/// (the front wheel drove it a wheelbase earlier): for a damper controller.
///
/// One per estimate of the rear corner. Point `k` lies at the rear wheel's odometer distance
/// `start_m + k · dx_m` (the grid point at or after the wheel, then every 5 cm for 3 m);
/// `z_r_m[k]` is the road height there when bit `k` of `valid` is set (else 0), and `eta_s[k]`
/// when the wheel gets there at the sample's speed, seconds after the sample's time `t_s`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("roadprof.RearPreview.v1")]
#[repr(C)]
pub struct RearPreview {
    /// `seq` of the rear corner's sample this preview was computed at.
    pub seq: u64,
    /// Publish time, `CLOCK_MONOTONIC` ns.
    pub t_ns: u64,
    /// Acquisition publish time of the sample whose arrival produced the rear estimate (its
    /// `source_t_ns`): `t_ns − source_t_ns` is the latency acquisition → preview.
    pub source_t_ns: u64,
    /// Time of that sample, s.
    pub t_s: f64,
    /// Speed at that sample, m/s (0 with `V_MISSING`).
    pub v_mps: f64,
    /// The rear wheel's odometer at that sample, m.
    pub distance_m: f64,
    /// Odometer distance of point 0, m (≥ `distance_m`, less than one step ahead of it).
    pub start_m: f64,
    /// Grid step, m ([`PREVIEW_DX_M`]).
    pub dx_m: f64,
    /// Road height at each point, m (0 where `valid` has no bit).
    pub z_r_m: [f64; PREVIEW_POINTS],
    /// When the wheel reaches each point at the current speed, s after `t_s` (0 while
    /// standing, see [`preview_flags::STANDING`]).
    pub eta_s: [f32; PREVIEW_POINTS],
    /// Bit `k`: point `k` is known (the front wheel has been there and its estimate is still
    /// held).
    pub valid: u64,
    /// [`Corner`] wire index (RL or RR).
    pub corner: u8,
    /// [`preview_flags`] bits.
    pub flags: u8,
    /// Points used ([`PREVIEW_POINTS`]).
    pub points: u8,
    /// Zero.
    pub reserved: [u8; 5],
}

impl Default for RearPreview {
    fn default() -> Self {
        RearPreview {
            seq: 0,
            t_ns: 0,
            source_t_ns: 0,
            t_s: 0.0,
            v_mps: 0.0,
            distance_m: 0.0,
            start_m: 0.0,
            dx_m: PREVIEW_DX_M,
            z_r_m: [0.0; PREVIEW_POINTS],
            eta_s: [0.0; PREVIEW_POINTS],
            valid: 0,
            corner: Corner::RL as u8,
            flags: 0,
            points: PREVIEW_POINTS as u8,
            reserved: [0; 5],
        }
    }
}

impl RearPreview {
    /// True for an end-of-drive marker.
    pub fn is_end_of_drive(&self) -> bool {
        self.flags & preview_flags::END_OF_DRIVE != 0
    }

    /// The height at point `k`, when known.
    pub fn at(&self, k: usize) -> Option<f64> {
        (k < PREVIEW_POINTS && self.valid & (1 << k) != 0).then(|| self.z_r_m[k])
    }
}

/// Bits of [`SegmentRecord::flags`]: which optional fields carry a value (a field without its
/// bit is 0 and unknown).
pub mod segment_flags {
    /// `class` is decided.
    pub const CLASS: u8 = 1 << 0;
    /// `gd_n0_m3` is known.
    pub const GD: u8 = 1 << 1;
    /// `waviness` is known.
    pub const WAVINESS: u8 = 1 << 2;
    /// `iri_m_per_km` is known (not in the IRI's lead-in, not too much invalid road).
    pub const IRI: u8 = 1 << 3;
    /// `lat_deg`, `lon_deg` are the segment's midpoint.
    pub const POSITION: u8 = 1 << 4;
    /// `start_lat_deg` … `end_lon_deg` are the segment's ends.
    pub const ENDS: u8 = 1 << 6;
    /// Not a segment: the corner's drive is over and its last segment was sent (`seq` is the
    /// next index).
    pub const END_OF_DRIVE: u8 = 1 << 5;
}

/// One road segment of one corner (the estimator's `classify::RoadSegment` on the wire): the
/// summary of `length_m` of road the corner drove.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("roadprof.SegmentRecord.v2")]
#[repr(C)]
pub struct SegmentRecord {
    /// Index of the segment along the corner's drive (0 = the first length): consecutive per
    /// corner, so a lost segment is a `seq` gap.
    pub seq: u64,
    /// Publish time, `CLOCK_MONOTONIC` ns.
    pub t_ns: u64,
    /// Samples in the segment.
    pub samples: u64,
    /// Start along the corner's odometer, m.
    pub start_m: f64,
    /// End, m.
    pub end_m: f64,
    /// Time the corner entered the segment, s.
    pub t_start_s: f64,
    /// Time of its last sample in the segment, s.
    pub t_end_s: f64,
    /// Median Gd(n0), m³ (with `GD`).
    pub gd_n0_m3: f64,
    /// Median waviness (with `WAVINESS`).
    pub waviness: f64,
    /// IRI of the estimated road, m/km (with `IRI`).
    pub iri_m_per_km: f64,
    /// Midpoint latitude, degrees (with `POSITION`).
    pub lat_deg: f64,
    /// Midpoint longitude, degrees (with `POSITION`).
    pub lon_deg: f64,
    /// Latitude at the start, degrees (with `ENDS`).
    pub start_lat_deg: f64,
    /// Longitude at the start, degrees (with `ENDS`).
    pub start_lon_deg: f64,
    /// Latitude at the end, degrees (with `ENDS`).
    pub end_lat_deg: f64,
    /// Longitude at the end, degrees (with `ENDS`).
    pub end_lon_deg: f64,
    /// Short events reported in the segment.
    pub events: u32,
    /// [`Corner`] wire index.
    pub corner: u8,
    /// Most frequent class index (with `CLASS`), else [`CLASS_NONE`].
    pub class: u8,
    /// [`segment_flags`] bits.
    pub flags: u8,
    /// Zero.
    pub reserved: u8,
}

impl Default for SegmentRecord {
    fn default() -> Self {
        SegmentRecord {
            seq: 0,
            t_ns: 0,
            samples: 0,
            start_m: 0.0,
            end_m: 0.0,
            t_start_s: 0.0,
            t_end_s: 0.0,
            gd_n0_m3: 0.0,
            waviness: 0.0,
            iri_m_per_km: 0.0,
            lat_deg: 0.0,
            lon_deg: 0.0,
            start_lat_deg: 0.0,
            start_lon_deg: 0.0,
            end_lat_deg: 0.0,
            end_lon_deg: 0.0,
            events: 0,
            corner: 0,
            class: CLASS_NONE,
            flags: 0,
            reserved: 0,
        }
    }
}

impl SegmentRecord {
    /// True for an end-of-drive marker.
    pub fn is_end_of_drive(&self) -> bool {
        self.flags & segment_flags::END_OF_DRIVE != 0
    }

    /// The value of an optional field: `Some(x)` when `flag` is set.
    pub fn field(&self, flag: u8, x: f64) -> Option<f64> {
        (self.flags & flag != 0).then_some(x)
    }

    /// The decided class.
    pub fn class(&self) -> Option<WireClass> {
        class_from_wire(self.class).ok().flatten()
    }
}

/// Bits of [`VehicleState::flags`].
pub mod vehicle_flags {
    /// `class` and `gd_n0_m3` are decided.
    pub const CLASS: u8 = 1 << 0;
    /// Both rear wheels have passed the position and are counted; without it the state was
    /// sent before they got there (a long stop filled the waiting queue, or the drive ended).
    pub const REAR_CONFIRMED: u8 = 1 << 1;
    /// Not a state: the front axle's drive is over.
    pub const END_OF_DRIVE: u8 = 1 << 2;
    /// `lat_deg` and `lon_deg` hold the front axle's position (the drive has position fixes).
    pub const POSITION: u8 = 1 << 3;
}

/// The car's road at the front axle's position: the class fused from the four corners (both
/// tracks; the rear wheels counted when they pass the same position a wheelbase later).
///
/// One per front-left sample, sent once the rear wheels have confirmed its position.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("roadprof.VehicleState.v2")]
#[repr(C)]
pub struct VehicleState {
    /// `seq` of the front-left sample this state describes.
    pub seq: u64,
    /// Publish time, `CLOCK_MONOTONIC` ns.
    pub t_ns: u64,
    /// Acquisition publish time of the sample whose arrival produced the front-left state.
    pub source_t_ns: u64,
    /// Time of the front-left sample, s.
    pub t_s: f64,
    /// Speed there, m/s.
    pub v_mps: f64,
    /// The front axle's odometer (front-left), m.
    pub distance_m: f64,
    /// Fused Gd(n0), m³: the Gd(n0) at the mean class coordinate of the corners that voted for
    /// the fused class (with `CLASS`, else 0).
    pub gd_n0_m3: f64,
    /// Latitude of the front axle, degrees (with `POSITION`, else 0): the position fixes
    /// interpolated along the odometer.
    pub lat_deg: f64,
    /// Longitude of the front axle, degrees (with `POSITION`, else 0).
    pub lon_deg: f64,
    /// Fused class index, or [`CLASS_NONE`].
    pub class: u8,
    /// Corners counted, bit [`Corner::index`] each.
    pub corners: u8,
    /// [`vehicle_flags`] bits.
    pub flags: u8,
    /// Front-left's wire index (the state's corner is the front axle's).
    pub corner: u8,
    /// Zero.
    pub reserved: [u8; 4],
}

impl Default for VehicleState {
    fn default() -> Self {
        VehicleState {
            seq: 0,
            t_ns: 0,
            source_t_ns: 0,
            t_s: 0.0,
            v_mps: 0.0,
            distance_m: 0.0,
            gd_n0_m3: 0.0,
            lat_deg: 0.0,
            lon_deg: 0.0,
            class: CLASS_NONE,
            corners: 0,
            flags: 0,
            corner: Corner::FL as u8,
            reserved: [0; 4],
        }
    }
}

impl VehicleState {
    /// True for an end-of-drive marker.
    pub fn is_end_of_drive(&self) -> bool {
        self.flags & vehicle_flags::END_OF_DRIVE != 0
    }

    /// The fused class.
    pub fn class(&self) -> Option<WireClass> {
        class_from_wire(self.class).ok().flatten()
    }
}

// ---------------------------------------------------------------------------------------------
// PositionFix
// ---------------------------------------------------------------------------------------------

/// Bits of [`PositionFix::flags`].
pub mod position_flags {
    /// Not a fix: the drive is over (the fixes after it belong to the next drive).
    pub const END_OF_DRIVE: u8 = 1 << 0;
}

/// One position fix of the car (GNSS at its own rate, taken as the front axle's position),
/// stamped with the drive time of the sample it came with: the vehicle service places it on
/// the odometer and interpolates between fixes.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("roadprof.PositionFix.v1")]
#[repr(C)]
pub struct PositionFix {
    /// Fix counter (+1 per message, end-of-drive markers included; from 0 at each drive).
    pub seq: u64,
    /// Publish time, `CLOCK_MONOTONIC` ns.
    pub t_ns: u64,
    /// Drive time of the fix, s (the time of the samples published with it).
    pub t_s: f64,
    /// Latitude, degrees (−90…90).
    pub lat_deg: f64,
    /// Longitude, degrees (−180…180).
    pub lon_deg: f64,
    /// [`position_flags`] bits.
    pub flags: u8,
    /// Zero.
    pub reserved: [u8; 7],
}

impl Default for PositionFix {
    fn default() -> Self {
        PositionFix {
            seq: 0,
            t_ns: 0,
            t_s: 0.0,
            lat_deg: 0.0,
            lon_deg: 0.0,
            flags: 0,
            reserved: [0; 7],
        }
    }
}

impl PositionFix {
    /// True for an end-of-drive marker.
    pub fn is_end_of_drive(&self) -> bool {
        self.flags & position_flags::END_OF_DRIVE != 0
    }
}

// ---------------------------------------------------------------------------------------------
// Heartbeat
// ---------------------------------------------------------------------------------------------

/// Which process sent a heartbeat.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(u8)]
pub enum ServiceKind {
    /// `roadprof-acquisition`.
    Acquisition = 0,
    /// `roadprof-observer`.
    Observer = 1,
    /// `roadprof-classifier`.
    Classifier = 2,
    /// `roadprof-gateway`.
    Gateway = 3,
    /// `roadprof-vehicle`.
    Vehicle = 4,
}

impl ServiceKind {
    /// Every kind, in wire order.
    pub const ALL: [ServiceKind; 5] = [
        ServiceKind::Acquisition,
        ServiceKind::Observer,
        ServiceKind::Classifier,
        ServiceKind::Gateway,
        ServiceKind::Vehicle,
    ];

    /// The name (also the binary's suffix: `roadprof-<name>`).
    pub fn name(self) -> &'static str {
        match self {
            ServiceKind::Acquisition => "acquisition",
            ServiceKind::Observer => "observer",
            ServiceKind::Classifier => "classifier",
            ServiceKind::Gateway => "gateway",
            ServiceKind::Vehicle => "vehicle",
        }
    }

    /// From the wire byte.
    pub fn from_wire(v: u8) -> Option<ServiceKind> {
        ServiceKind::ALL.get(usize::from(v)).copied()
    }
}

/// Bits of [`Heartbeat::state`].
pub mod heartbeat_state {
    /// Running normally.
    pub const RUNNING: u8 = 0;
    /// The source has finished its drive (acquisition) / the last end-of-drive went through.
    pub const DRIVE_DONE: u8 = 1;
    /// The source stopped on an error (e.g. a malformed CSV).
    pub const SOURCE_ERROR: u8 = 2;
    /// The process is shutting down (last heartbeat).
    pub const STOPPING: u8 = 3;
}

/// Liveness and counters of one service, published about once a second (and on changes of
/// `state`). Per-corner arrays are indexed by [`Corner::index`].
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("roadprof.Heartbeat.v1")]
#[repr(C)]
pub struct Heartbeat {
    /// Per-publisher heartbeat counter.
    pub seq: u64,
    /// Publish time, `CLOCK_MONOTONIC` ns.
    pub t_ns: u64,
    /// When the process started, `CLOCK_MONOTONIC` ns.
    pub started_ns: u64,
    /// Messages received per corner (acquisition: samples produced).
    pub received: [u64; MAX_CORNERS],
    /// Messages published per corner.
    pub published: [u64; MAX_CORNERS],
    /// Upstream messages lost per corner: the sum of `seq` gaps seen.
    pub lost: [u64; MAX_CORNERS],
    /// Samples with a missing/out-of-range channel per corner (flagged, treated as missing).
    pub invalid: [u64; MAX_CORNERS],
    /// Sends that failed (no loan available, …).
    pub publish_errors: u64,
    /// Settings changes applied since start.
    pub settings_changes: u64,
    /// Process id.
    pub pid: u32,
    /// [`ServiceKind`] wire value.
    pub service: u8,
    /// [`heartbeat_state`] value.
    pub state: u8,
    /// Number of corners this service handles.
    pub corners: u8,
    /// Zero.
    pub reserved: u8,
}

impl Default for Heartbeat {
    fn default() -> Self {
        Heartbeat {
            seq: 0,
            t_ns: 0,
            started_ns: 0,
            received: [0; MAX_CORNERS],
            published: [0; MAX_CORNERS],
            lost: [0; MAX_CORNERS],
            invalid: [0; MAX_CORNERS],
            publish_errors: 0,
            settings_changes: 0,
            pid: 0,
            service: 0,
            state: heartbeat_state::RUNNING,
            corners: 0,
            reserved: 0,
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Live settings
// ---------------------------------------------------------------------------------------------

/// Longest settings document in a request or response, bytes (UTF-8 JSON).
pub const SETTINGS_DOC_LEN: usize = 4096;
/// Longest field path in a response, bytes (`observer.kalman.smoother_lag_s`).
pub const SETTINGS_FIELD_LEN: usize = 64;
/// Longest reason text in a response, bytes.
pub const SETTINGS_MESSAGE_LEN: usize = 256;

/// What a [`SettingsRequest`] asks.
pub mod settings_op {
    /// Read the service's effective settings (the response's document).
    pub const GET: u8 = 0;
    /// Validate the change and build the service's stages from it, without applying it.
    pub const CHECK: u8 = 1;
    /// Validate the change completely, then apply all of it at once, between two samples (one
    /// rebuild); a change that fails anywhere applies nothing.
    pub const APPLY: u8 = 2;
}

/// Outcome of a [`SettingsRequest`].
pub mod settings_status {
    /// Done (for APPLY: applied); the document is the effective settings.
    pub const OK: u8 = 0;
    /// Refused (out of range, wrong type, not live-tunable, wrong service, does not build);
    /// nothing changed. `field` and `message` say what and why.
    pub const REJECTED: u8 = 2;
    /// A field that does not exist; nothing changed.
    pub const UNKNOWN_FIELD: u8 = 3;
}

/// A live-settings request carrying a whole change: a JSON document grouped like the
/// method-settings file, e.g. `{"observer":{"kalman":{"smoother_lag_s":0.3,"settle_s":2}}}`.
///
/// One request is one atomic change: the service validates every field of it, builds its
/// stages from the result, and only then applies it (`APPLY`), or answers without applying
/// (`CHECK`, the first phase of a change across several services).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("roadprof.SettingsRequest.v2")]
#[repr(C)]
pub struct SettingsRequest {
    /// Per-client request counter (echoed).
    pub seq: u64,
    /// Send time, `CLOCK_MONOTONIC` ns.
    pub t_ns: u64,
    /// [`settings_op`] value.
    pub op: u8,
    /// Zero.
    pub reserved: [u8; 3],
    /// Bytes of `doc` used.
    pub len: u32,
    /// The change (CHECK, APPLY), UTF-8 JSON; empty for GET.
    pub doc: [u8; SETTINGS_DOC_LEN],
}

impl SettingsRequest {
    /// A request to read the effective settings.
    pub fn get() -> Self {
        SettingsRequest {
            seq: 0,
            t_ns: 0,
            op: settings_op::GET,
            reserved: [0; 3],
            len: 0,
            doc: [0; SETTINGS_DOC_LEN],
        }
    }

    /// A request `op` carrying the change `doc`; a document too long for the message is an
    /// error, never cut.
    pub fn with_doc(op: u8, doc: &str) -> Result<Self, ProtoError> {
        let mut r = SettingsRequest::get();
        r.op = op;
        r.len = copy_doc(&mut r.doc, doc)?;
        Ok(r)
    }

    /// The document as text (`""` when the length or the UTF-8 is broken).
    pub fn doc(&self) -> &str {
        doc_of(&self.doc, self.len)
    }
}

/// The answer to a [`SettingsRequest`].
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("roadprof.SettingsResponse.v2")]
#[repr(C)]
pub struct SettingsResponse {
    /// `seq` of the request answered.
    pub seq: u64,
    /// Answer time, `CLOCK_MONOTONIC` ns.
    pub t_ns: u64,
    /// Total settings changes applied by this service so far.
    pub changes: u64,
    /// [`settings_status`] value.
    pub status: u8,
    /// Zero.
    pub reserved: [u8; 3],
    /// Bytes of `doc` used.
    pub len: u32,
    /// The (first) field refused, dotted path, zero padded; empty when not about one field.
    pub field: [u8; SETTINGS_FIELD_LEN],
    /// Reason or note, UTF-8, zero padded.
    pub message: [u8; SETTINGS_MESSAGE_LEN],
    /// The service's effective settings after the request, UTF-8 JSON of its group
    /// (`{"observer":{...}}`).
    pub doc: [u8; SETTINGS_DOC_LEN],
}

impl SettingsResponse {
    /// A response without a document (texts longer than their fields are cut at a character
    /// boundary).
    pub fn new(seq: u64, status: u8, field: &str, message: &str) -> Self {
        SettingsResponse {
            seq,
            t_ns: 0,
            changes: 0,
            status,
            reserved: [0; 3],
            len: 0,
            field: fixed_str(field),
            message: fixed_str(message),
            doc: [0; SETTINGS_DOC_LEN],
        }
    }

    /// Sets the document; one too long for the message is an error, never cut.
    pub fn set_doc(&mut self, doc: &str) -> Result<(), ProtoError> {
        self.len = copy_doc(&mut self.doc, doc)?;
        Ok(())
    }

    /// The field refused, as text.
    pub fn field(&self) -> &str {
        str_of(&self.field)
    }

    /// The message as text.
    pub fn message(&self) -> &str {
        str_of(&self.message)
    }

    /// The document as text (`""` when the length or the UTF-8 is broken).
    pub fn doc(&self) -> &str {
        doc_of(&self.doc, self.len)
    }
}

fn copy_doc(dst: &mut [u8; SETTINGS_DOC_LEN], doc: &str) -> Result<u32, ProtoError> {
    if doc.len() > SETTINGS_DOC_LEN {
        return Err(ProtoError::DocTooLong(doc.len()));
    }
    dst[..doc.len()].copy_from_slice(doc.as_bytes());
    dst[doc.len()..].fill(0);
    // SETTINGS_DOC_LEN fits in u32.
    Ok(doc.len() as u32)
}

fn doc_of(bytes: &[u8], len: u32) -> &str {
    bytes
        .get(..len as usize)
        .and_then(|b| std::str::from_utf8(b).ok())
        .unwrap_or("")
}

/// `s` in a zero-padded fixed array, cut at a character boundary.
fn fixed_str<const N: usize>(s: &str) -> [u8; N] {
    let mut out = [0u8; N];
    let mut end = s.len().min(N);
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    out[..end].copy_from_slice(&s.as_bytes()[..end]);
    out
}

fn str_of(bytes: &[u8]) -> &str {
    let end = bytes.iter().position(|b| *b == 0).unwrap_or(bytes.len());
    std::str::from_utf8(&bytes[..end]).unwrap_or("")
}

// ---------------------------------------------------------------------------------------------
// Service names and QoS
// ---------------------------------------------------------------------------------------------

/// Checks a vehicle id: 1–32 characters of `A-Z a-z 0-9 _ -`.
pub fn check_vehicle_id(id: &str) -> Result<(), ProtoError> {
    let ok = !id.is_empty()
        && id.len() <= 32
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
    if ok {
        Ok(())
    } else {
        Err(ProtoError::BadVehicleId(id.to_string()))
    }
}

/// iceoryx2 service names of one vehicle.
pub mod names {
    /// `roadprof/<vehicle>/samples` ([`super::CornerSample`]).
    pub fn samples(vehicle: &str) -> String {
        format!("roadprof/{vehicle}/samples")
    }
    /// `roadprof/<vehicle>/estimates` ([`super::RoadEstimate`]).
    pub fn estimates(vehicle: &str) -> String {
        format!("roadprof/{vehicle}/estimates")
    }
    /// `roadprof/<vehicle>/states` ([`super::RoadState`]).
    pub fn states(vehicle: &str) -> String {
        format!("roadprof/{vehicle}/states")
    }
    /// `roadprof/<vehicle>/heartbeat` ([`super::Heartbeat`]).
    pub fn heartbeat(vehicle: &str) -> String {
        format!("roadprof/{vehicle}/heartbeat")
    }
    /// `roadprof/<vehicle>/preview` ([`super::RearPreview`]).
    pub fn preview(vehicle: &str) -> String {
        format!("roadprof/{vehicle}/preview")
    }
    /// `roadprof/<vehicle>/segments` ([`super::SegmentRecord`]).
    pub fn segments(vehicle: &str) -> String {
        format!("roadprof/{vehicle}/segments")
    }
    /// `roadprof/<vehicle>/vehicle` ([`super::VehicleState`]).
    pub fn vehicle(vehicle: &str) -> String {
        format!("roadprof/{vehicle}/vehicle")
    }
    /// `roadprof/<vehicle>/positions` ([`super::PositionFix`]).
    pub fn positions(vehicle: &str) -> String {
        format!("roadprof/{vehicle}/positions")
    }
    /// `roadprof/<vehicle>/settings/<service>` (request-response).
    pub fn settings(vehicle: &str, service: &str) -> String {
        format!("roadprof/{vehicle}/settings/{service}")
    }
}

/// Quality-of-service constants every process uses when it opens or creates a service.
pub mod qos {
    /// History of the data streams: none (a restarted subscriber must not see old samples).
    pub const DATA_HISTORY: usize = 0;
    /// Subscriber buffer of the data streams: 1 s of 4 corners × 1 kHz.
    pub const DATA_SUBSCRIBER_BUFFER: usize = 4096;
    /// Publishers per data stream: the producer plus room for a restarted one whose dead
    /// predecessor is not cleaned up yet.
    pub const DATA_MAX_PUBLISHERS: usize = 4;
    /// Subscribers per data stream: the next stage, `up`, the gateway and several `tap`s.
    pub const DATA_MAX_SUBSCRIBERS: usize = 12;
    /// Nodes per service.
    pub const MAX_NODES: usize = 24;
    /// Heartbeat history: a few, so a late `up`/gateway sees the services' last heartbeats at once.
    pub const HEARTBEAT_HISTORY: usize = 4;
    /// Heartbeat subscriber buffer.
    pub const HEARTBEAT_SUBSCRIBER_BUFFER: usize = 64;
    /// Heartbeat publishers: every service, restarts included.
    pub const HEARTBEAT_MAX_PUBLISHERS: usize = 16;
    /// Heartbeat subscribers.
    pub const HEARTBEAT_MAX_SUBSCRIBERS: usize = 12;
    /// Notifiers per event service.
    pub const EVENT_MAX_NOTIFIERS: usize = 16;
    /// Listeners per event service.
    pub const EVENT_MAX_LISTENERS: usize = 16;
    /// Settings clients per service (`up`, gateway, command-line tools).
    pub const SETTINGS_MAX_CLIENTS: usize = 8;
    /// Settings servers per service (the service, plus a restarted one).
    pub const SETTINGS_MAX_SERVERS: usize = 2;
    /// Heartbeat period, ms.
    pub const HEARTBEAT_PERIOD_MS: u64 = 500;
}

pub use qos::DATA_SUBSCRIBER_BUFFER;

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use std::mem::{align_of, offset_of, size_of};

    #[test]
    fn the_documented_message_sizes_are_the_real_ones() {
        let readme = include_str!("../../README.md");
        let crate_doc = include_str!("lib.rs");
        for (name, size) in [
            ("CornerSample", size_of::<CornerSample>()),
            ("RoadEstimate", size_of::<RoadEstimate>()),
            ("RoadState", size_of::<RoadState>()),
            ("RearPreview", size_of::<RearPreview>()),
            ("SegmentRecord", size_of::<SegmentRecord>()),
            ("VehicleState", size_of::<VehicleState>()),
            ("PositionFix", size_of::<PositionFix>()),
        ] {
            let readme_row = format!("| `{name}` ({size} B) |");
            assert!(readme.contains(&readme_row), "README.md lacks {readme_row}");
            let doc_row = format!("| [`{name}`] ({size} B) |");
            assert!(
                crate_doc.contains(&doc_row),
                "the crate doc lacks {doc_row}"
            );
        }
    }

    #[test]
    fn layouts_are_pinned() {
        assert_eq!(size_of::<CornerSample>(), 96);
        assert_eq!(align_of::<CornerSample>(), 8);
        assert_eq!(offset_of!(CornerSample, seq), 0);
        assert_eq!(offset_of!(CornerSample, t_ns), 8);
        assert_eq!(offset_of!(CornerSample, invalid), 88);
        assert_eq!(offset_of!(CornerSample, corner), 90);
        assert_eq!(offset_of!(CornerSample, flags), 92);

        assert_eq!(size_of::<RoadEstimate>(), 104);
        assert_eq!(align_of::<RoadEstimate>(), 8);
        assert_eq!(offset_of!(RoadEstimate, t_s), 24);
        assert_eq!(offset_of!(RoadEstimate, m_s_kg), 48);
        assert_eq!(offset_of!(RoadEstimate, m_us_kg), 56);
        assert_eq!(offset_of!(RoadEstimate, k_t_n_per_m), 64);
        assert_eq!(offset_of!(RoadEstimate, body_accel_bias_mps2), 72);
        assert_eq!(offset_of!(RoadEstimate, corner), 80);
        assert_eq!(offset_of!(RoadEstimate, adaptation_resets), 84);
        assert_eq!(offset_of!(RoadEstimate, wheel_refits), 88);
        assert_eq!(offset_of!(RoadEstimate, wheel_refit_resets), 92);
        assert_eq!(offset_of!(RoadEstimate, moving_stops), 96);

        assert_eq!(size_of::<RoadState>(), 176);
        assert_eq!(align_of::<RoadState>(), 8);
        assert_eq!(offset_of!(RoadState, gd_n0_m3), 80);
        assert_eq!(offset_of!(RoadState, waviness), 88);
        assert_eq!(offset_of!(RoadState, event_depth_m), 96);
        assert_eq!(offset_of!(RoadState, event_distance_m), 112);
        assert_eq!(offset_of!(RoadState, m_s_kg), 120);
        assert_eq!(offset_of!(RoadState, m_us_kg), 128);
        assert_eq!(offset_of!(RoadState, k_t_n_per_m), 136);
        assert_eq!(offset_of!(RoadState, body_accel_bias_mps2), 144);
        assert_eq!(offset_of!(RoadState, corner), 152);
        assert_eq!(offset_of!(RoadState, class), 153);
        assert_eq!(offset_of!(RoadState, event_kind), 155);
        assert_eq!(offset_of!(RoadState, adaptation_resets), 156);
        assert_eq!(offset_of!(RoadState, wheel_refits), 160);
        assert_eq!(offset_of!(RoadState, wheel_refit_resets), 164);
        assert_eq!(offset_of!(RoadState, moving_stops), 168);

        assert_eq!(size_of::<RearPreview>(), 800);
        assert_eq!(align_of::<RearPreview>(), 8);
        assert_eq!(offset_of!(RearPreview, z_r_m), 64);
        assert_eq!(offset_of!(RearPreview, valid), 784);
        assert_eq!(offset_of!(RearPreview, corner), 792);
        assert_eq!(size_of::<SegmentRecord>(), 136);
        assert_eq!(offset_of!(SegmentRecord, start_lat_deg), 96);
        assert_eq!(offset_of!(SegmentRecord, events), 128);
        assert_eq!(offset_of!(SegmentRecord, flags), 134);
        assert_eq!(size_of::<VehicleState>(), 80);
        assert_eq!(offset_of!(VehicleState, lat_deg), 56);
        assert_eq!(offset_of!(VehicleState, class), 72);
        assert_eq!(size_of::<PositionFix>(), 48);
        assert_eq!(offset_of!(PositionFix, flags), 40);

        assert_eq!(size_of::<Heartbeat>(), 176);
        assert_eq!(align_of::<Heartbeat>(), 8);
        assert_eq!(offset_of!(Heartbeat, pid), 168);

        assert_eq!(size_of::<SettingsRequest>(), 4120);
        assert_eq!(align_of::<SettingsRequest>(), 8);
        assert_eq!(size_of::<SettingsResponse>(), 4448);
        assert_eq!(align_of::<SettingsResponse>(), 8);
    }

    #[test]
    fn type_names_are_versioned() {
        use iceoryx2::prelude::ZeroCopySend;
        // SAFETY-free: `type_name` is an unsafe fn of the trait only by signature.
        let names = [
            type_name_of::<CornerSample>(),
            type_name_of::<RoadEstimate>(),
            type_name_of::<RoadState>(),
            type_name_of::<Heartbeat>(),
            type_name_of::<SettingsRequest>(),
            type_name_of::<SettingsResponse>(),
            type_name_of::<RearPreview>(),
            type_name_of::<SegmentRecord>(),
            type_name_of::<VehicleState>(),
            type_name_of::<PositionFix>(),
        ];
        assert_eq!(
            names,
            [
                "roadprof.CornerSample.v1",
                "roadprof.RoadEstimate.v6",
                "roadprof.RoadState.v6",
                "roadprof.Heartbeat.v1",
                "roadprof.SettingsRequest.v2",
                "roadprof.SettingsResponse.v2",
                "roadprof.RearPreview.v1",
                "roadprof.SegmentRecord.v2",
                "roadprof.VehicleState.v2",
                "roadprof.PositionFix.v1"
            ]
        );
        fn type_name_of<T: ZeroCopySend>() -> &'static str {
            #[allow(unsafe_code)]
            // The trait marks it unsafe because implementors promise layout stability; reading
            // the name has no precondition.
            unsafe {
                <T as ZeroCopySend>::type_name()
            }
        }
    }

    #[test]
    fn wire_enums_reject_unknown_values() {
        assert_eq!(Corner::try_from(3).unwrap(), Corner::RR);
        assert!(Corner::try_from(4).is_err());
        assert_eq!(class_from_wire(7).unwrap(), Some(WireClass::H));
        assert!(class_from_wire(8).is_err());
        assert_eq!(Corner::from_name("rl"), Some(Corner::RL));
    }

    #[test]
    fn names_and_ids() {
        assert_eq!(names::samples("car-1"), "roadprof/car-1/samples");
        assert_eq!(
            names::settings("car-1", "observer"),
            "roadprof/car-1/settings/observer"
        );
        assert!(check_vehicle_id("test_42-a").is_ok());
        for bad in ["", "a/b", "with space", &"x".repeat(33)] {
            assert!(check_vehicle_id(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn settings_texts_are_cut_safely_and_documents_never() {
        let doc = r#"{"observer":{"kalman":{"smoother_lag_s":0.3}}}"#;
        let r = SettingsRequest::with_doc(settings_op::APPLY, doc).unwrap();
        assert_eq!((r.op, r.doc()), (settings_op::APPLY, doc));
        assert_eq!(SettingsRequest::get().doc(), "");
        let long = "é".repeat(200);
        let mut resp = SettingsResponse::new(1, settings_status::REJECTED, &long, &long);
        assert_eq!(resp.message().chars().count(), SETTINGS_MESSAGE_LEN / 2);
        assert_eq!(resp.field().chars().count(), SETTINGS_FIELD_LEN / 2);
        // A document that does not fit is refused whole, not cut into invalid JSON.
        let big = "x".repeat(SETTINGS_DOC_LEN + 1);
        assert!(matches!(
            SettingsRequest::with_doc(settings_op::CHECK, &big),
            Err(ProtoError::DocTooLong(n)) if n == SETTINGS_DOC_LEN + 1
        ));
        assert!(resp.set_doc(&big).is_err());
        resp.set_doc(doc).unwrap();
        assert_eq!(resp.doc(), doc);
        // A corrupt length reads as empty, not out of bounds.
        resp.len = u32::MAX;
        assert_eq!(resp.doc(), "");
    }
}
