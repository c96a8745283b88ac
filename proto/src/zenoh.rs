//! What remote subscribers receive over Zenoh: key expressions and the versioned JSON of each
//! message (published by `roadprof-gateway`).
//!
//! | key | payload |
//! |---|---|
//! | `roadprof/<vehicle>/<corner>/state` | [`StateMessage`], on every class change and at the gateway's `state_hz` |
//! | `roadprof/<vehicle>/<corner>/road` | [`RoadMessage`], decimated road estimate (off by default) |
//! | `roadprof/<vehicle>/<corner>/segment` | [`SegmentMessage`], one per segment of road (100 m by default) the corner has driven |
//! | `roadprof/<vehicle>/vehicle` | [`VehicleMessage`], the class fused from the four corners at the front axle, on every class change and at the gateway's `state_hz` |
//! | `roadprof/<vehicle>/gateway` | liveliness token: present while the gateway runs |
//! | `roadprof/<vehicle>/**` | queryable: each corner's latest [`StateMessage`] |
//!
//! Every message carries `"v": 1` ([`WIRE_VERSION`]). An incompatible change bumps it; adding
//! a field at the end is compatible (readers ignore unknown fields, so decoding here does not
//! deny them). JSON has no NaN: unknown numbers are `null`. [`encode_state`]/[`decode_state`]
//! (and the road pair) are the only way in and out; the golden tests pin their bytes.

use serde::{Deserialize, Serialize};

use crate::{Corner, EventKind, WireClass};

/// Version of the JSON below.
pub const WIRE_VERSION: u32 = 1;

/// Nanoseconds since the Unix epoch now (0 if the clock is before 1970): the clock of every
/// message's `stamp_ns`, so hosts with synchronised clocks can compare them.
pub fn unix_now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// Key of a corner's state publications.
pub fn state_key(vehicle: &str, corner: Corner) -> String {
    format!("roadprof/{vehicle}/{}/state", corner.name())
}

/// Key of a corner's road-estimate publications.
pub fn road_key(vehicle: &str, corner: Corner) -> String {
    format!("roadprof/{vehicle}/{}/road", corner.name())
}

/// Key of a corner's road-segment publications.
pub fn segment_key(vehicle: &str, corner: Corner) -> String {
    format!("roadprof/{vehicle}/{}/segment", corner.name())
}

/// Key of the fused vehicle-state publications.
pub fn vehicle_key(vehicle: &str) -> String {
    format!("roadprof/{vehicle}/vehicle")
}

/// Key of the gateway's liveliness token.
pub fn liveliness_key(vehicle: &str) -> String {
    format!("roadprof/{vehicle}/gateway")
}

/// Key expression the gateway's queryable serves.
pub fn query_key(vehicle: &str) -> String {
    format!("roadprof/{vehicle}/**")
}

/// What the classifier's decision is (`status` of a [`StateMessage`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    /// A class is decided.
    #[default]
    Ok,
    /// No class yet: not enough valid road seen (start-up, after a reset or a gap).
    Settling,
    /// No class: the car stands still (classification paused, not guessed).
    Standing,
    /// No class: the sample's speed was missing or the classifier output was not finite.
    Invalid,
}

/// `roadprof/<vehicle>/<corner>/state`, version 1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StateMessage {
    /// Wire version, [`WIRE_VERSION`].
    pub v: u32,
    /// Vehicle id.
    pub vehicle: String,
    /// Corner (`FL`, `FR`, `RL`, `RR`).
    pub corner: Corner,
    /// Per-corner sequence number of the classifier's state (gaps = states not received).
    pub seq: u64,
    /// Drive time of the sample, s.
    pub t_s: f64,
    /// Distance driven by this corner, m.
    pub distance_m: f64,
    /// Speed, m/s.
    pub speed_mps: f64,
    /// ISO 8608 class `A`–`H`, or `null` while no decision is made.
    pub class: Option<WireClass>,
    /// Displacement PSD Gd(n0) at n0 = 0.1 cycles/m, m³ (`null` when unknown).
    pub gd_n0_m3: Option<f64>,
    /// Dominant temporal frequency of the road, Hz (`null` when unknown).
    pub freq_hz: Option<f64>,
    /// Road amplitude, m (`null` when unknown).
    pub amplitude_m: Option<f64>,
    /// How deep Gd(n0) lies inside the class's band, 0..=1: 1 at the band's geometric centre,
    /// 0 at (or beyond) a class boundary; 0 without a class.
    pub confidence: f64,
    /// `ok`, `settling`, `standing` or `invalid`.
    pub status: Status,
    /// When the classifier published the state, ns since the Unix epoch (0 = unknown), so a
    /// subscriber with a synchronised clock can measure delivery latency.
    pub stamp_ns: u64,
    /// Fitted ISO 8608 waviness w (`null` when unknown). Added at the end: older readers ignore
    /// it, and older messages decode with `null`.
    #[serde(default)]
    pub waviness: Option<f64>,
    /// A short event reported on this state's sample (`null` when none).
    #[serde(default)]
    pub event: Option<EventMessage>,
    /// Sprung mass the observer's model uses for this corner, kg (the online estimate when it
    /// adapts); `null` for an observer without one. Added at the end, so version 1 still
    /// decodes (a message without it reads as `null`).
    #[serde(default)]
    pub m_s_kg: Option<f64>,
    /// Unsprung mass the observer's model uses for this corner, kg (the online wheel refit
    /// when it has taken over, else the calibrated value); `null` for an observer without one.
    /// Added at the end, as `m_s_kg`.
    #[serde(default)]
    pub m_us_kg: Option<f64>,
    /// Tyre stiffness the observer's model uses for this corner, N/m (as `m_us_kg`); `null`
    /// without one. Added at the end, as `m_s_kg`.
    #[serde(default)]
    pub k_t_n_per_m: Option<f64>,
    /// The body accelerometer's bias the observer takes off this corner's channel, m/s² (read
    /// off the stops; 0 while none is); `null` for an observer without a physical model. Added
    /// at the end, as `m_s_kg`.
    #[serde(default)]
    pub body_accel_bias_mps2: Option<f64>,
}

/// A short event on the road (pothole, bump, joint), part of a [`StateMessage`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EventMessage {
    /// `pothole`, `bump` or `joint`.
    pub kind: EventKind,
    /// Height relative to the road around it, m (negative = a hole).
    pub height_m: f64,
    /// Length along the road, m.
    pub length_m: f64,
    /// Distance driven by this corner at the event's start, m.
    pub distance_m: f64,
}

/// `roadprof/<vehicle>/<corner>/road`, version 1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RoadMessage {
    /// Wire version, [`WIRE_VERSION`].
    pub v: u32,
    /// Vehicle id.
    pub vehicle: String,
    /// Corner.
    pub corner: Corner,
    /// Per-corner sequence number of the observer's estimate.
    pub seq: u64,
    /// Drive time, s.
    pub t_s: f64,
    /// Estimated road height, m (`null` while the estimate is not valid).
    pub z_r_m: Option<f64>,
}

/// `roadprof/<vehicle>/<corner>/segment`, version 1: one stretch of road a corner drove, for
/// maps (its class, Gd(n0), waviness, IRI, events and position).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SegmentMessage {
    /// Wire version, [`WIRE_VERSION`].
    pub v: u32,
    /// Vehicle id.
    pub vehicle: String,
    /// Corner.
    pub corner: Corner,
    /// Start along the corner's odometer, m.
    pub start_m: f64,
    /// End, m.
    pub end_m: f64,
    /// Drive time at the start, s.
    pub t_start_s: f64,
    /// Drive time at the end, s.
    pub t_end_s: f64,
    /// Most frequent class over the segment (`null`: none decided).
    pub class: Option<WireClass>,
    /// Median Gd(n0), m³ (`null` when unknown).
    pub gd_n0_m3: Option<f64>,
    /// Median waviness (`null` when unknown).
    pub waviness: Option<f64>,
    /// IRI of the estimated road, m/km (`null` when unknown).
    pub iri_m_per_km: Option<f64>,
    /// Short events (potholes, bumps, joints) in the segment.
    pub events: u32,
    /// Latitude of the segment's midpoint, degrees (`null` without position).
    pub lat_deg: Option<f64>,
    /// Longitude of the segment's midpoint, degrees (`null` without position).
    pub lon_deg: Option<f64>,
    /// When the sender published the segment, ns since the Unix epoch (0 = unknown), so a map
    /// with a synchronised clock can measure delivery delay. Added at the end within version 1:
    /// older messages decode with 0.
    #[serde(default)]
    pub stamp_ns: u64,
    /// Latitude at the segment's start, degrees (`null` when unknown; a map then places the
    /// segment at its midpoint only). Added at the end within version 1.
    #[serde(default)]
    pub start_lat_deg: Option<f64>,
    /// Longitude at the segment's start, degrees (`null` when unknown).
    #[serde(default)]
    pub start_lon_deg: Option<f64>,
    /// Latitude at the segment's end, degrees (`null` when unknown).
    #[serde(default)]
    pub end_lat_deg: Option<f64>,
    /// Longitude at the segment's end, degrees (`null` when unknown).
    #[serde(default)]
    pub end_lon_deg: Option<f64>,
}

/// Key expression of every vehicle's segments (what a map subscribes to).
pub const ALL_SEGMENTS_KEY: &str = "roadprof/*/*/segment";

/// Prefix of the map's tile keys: `roadprof/map/<region>/<tile>`, where `<tile>` is the tile's
/// H3 cell (hexadecimal) and `<region>` its coarse parent cell, so map instances can split the
/// tile space by region with a key expression such as `roadprof/map/851f9a23fffffff/**`.
pub const MAP_PREFIX: &str = "roadprof/map";

/// Key of one map tile.
pub fn tile_key(region: &str, tile: &str) -> String {
    format!("{MAP_PREFIX}/{region}/{tile}")
}

/// `roadprof/map/<region>/<tile>`, version 1: what a map's queryable answers for one tile of
/// road, aggregated from every vehicle's segments that crossed it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TileMessage {
    /// Wire version, [`WIRE_VERSION`].
    pub v: u32,
    /// The tile's H3 cell, hexadecimal.
    pub tile: String,
    /// Latitude of the tile's centre, degrees.
    pub lat_deg: f64,
    /// Longitude of the tile's centre, degrees.
    pub lon_deg: f64,
    /// Class by weighted vote of the reports (`null`: no report had a class).
    pub class: Option<WireClass>,
    /// Median Gd(n0) of the reports, m³ (`null` when none had one).
    pub gd_n0_m3: Option<f64>,
    /// Median IRI of the reports, m/km (`null` when none had one).
    pub iri_m_per_km: Option<f64>,
    /// Reports (segments crossing the tile) counted.
    pub reports: u64,
    /// Distinct vehicles among them.
    pub vehicles: u64,
    /// First report's arrival, ms since the Unix epoch.
    pub first_seen_ms: u64,
    /// Last report's arrival, ms since the Unix epoch.
    pub last_seen_ms: u64,
}

/// Encodes a tile message.
pub fn encode_tile(m: &TileMessage) -> String {
    serde_json::to_string(m).unwrap_or_else(|_| String::from("{}"))
}

/// Decodes a tile message, checking its version.
pub fn decode_tile(bytes: &[u8]) -> Result<TileMessage, DecodeError> {
    let m: TileMessage = serde_json::from_slice(bytes)?;
    if m.v != WIRE_VERSION {
        return Err(DecodeError::Version { found: m.v });
    }
    Ok(m)
}

/// Encodes a segment message.
pub fn encode_segment(m: &SegmentMessage) -> String {
    serde_json::to_string(m).unwrap_or_else(|_| String::from("{}"))
}

/// Decodes a segment message, checking its version.
pub fn decode_segment(bytes: &[u8]) -> Result<SegmentMessage, DecodeError> {
    let m: SegmentMessage = serde_json::from_slice(bytes)?;
    if m.v != WIRE_VERSION {
        return Err(DecodeError::Version { found: m.v });
    }
    Ok(m)
}

/// `roadprof/<vehicle>/vehicle`, version 1: the car's road at its front axle, the class fused
/// from its corners (both tracks; the rear wheels when they pass the same position).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VehicleMessage {
    /// Wire version, [`WIRE_VERSION`].
    pub v: u32,
    /// Vehicle id.
    pub vehicle: String,
    /// Sequence number of the front-left sample described.
    pub seq: u64,
    /// Drive time of that sample, s.
    pub t_s: f64,
    /// The front axle's odometer, m.
    pub distance_m: f64,
    /// Speed, m/s.
    pub speed_mps: f64,
    /// Fused ISO 8608 class `A`–`H`, or `null` while none is decided.
    pub class: Option<WireClass>,
    /// Fused Gd(n0) (at the mean class coordinate of the corners that voted for `class`), m³
    /// (`null` when unknown).
    pub gd_n0_m3: Option<f64>,
    /// The corners counted, in corner order.
    pub corners: Vec<Corner>,
    /// True when both rear wheels had passed the position and are counted.
    pub rear_confirmed: bool,
    /// When the vehicle service published the state, ns since the Unix epoch (0 = unknown).
    pub stamp_ns: u64,
    /// Latitude of the front axle, degrees (`null` when the drive has no position fixes).
    /// Added after `stamp_ns` within version 1: older messages decode with `null`.
    #[serde(default)]
    pub lat_deg: Option<f64>,
    /// Longitude of the front axle, degrees (`null` without position fixes).
    #[serde(default)]
    pub lon_deg: Option<f64>,
}

impl VehicleMessage {
    /// The message of the vehicle service's `state`, published at `stamp_ns` (Unix ns).
    pub fn of_state(vehicle: &str, state: &crate::VehicleState, stamp_ns: u64) -> VehicleMessage {
        use crate::vehicle_flags;
        let decided = state.flags & vehicle_flags::CLASS != 0;
        let placed = state.flags & vehicle_flags::POSITION != 0;
        VehicleMessage {
            v: WIRE_VERSION,
            vehicle: vehicle.to_string(),
            seq: state.seq,
            t_s: state.t_s,
            distance_m: state.distance_m,
            speed_mps: state.v_mps,
            class: state.class().filter(|_| decided),
            gd_n0_m3: (decided && state.gd_n0_m3.is_finite()).then_some(state.gd_n0_m3),
            corners: Corner::ALL
                .into_iter()
                .filter(|c| state.corners & (1 << c.index()) != 0)
                .collect(),
            rear_confirmed: state.flags & vehicle_flags::REAR_CONFIRMED != 0,
            stamp_ns,
            lat_deg: placed.then_some(state.lat_deg),
            lon_deg: placed.then_some(state.lon_deg),
        }
    }
}

/// Encodes a vehicle message.
pub fn encode_vehicle(m: &VehicleMessage) -> String {
    serde_json::to_string(m).unwrap_or_else(|_| String::from("{}"))
}

/// Decodes a vehicle message, checking its version.
pub fn decode_vehicle(bytes: &[u8]) -> Result<VehicleMessage, DecodeError> {
    let m: VehicleMessage = serde_json::from_slice(bytes)?;
    if m.v != WIRE_VERSION {
        return Err(DecodeError::Version { found: m.v });
    }
    Ok(m)
}

/// Why a message could not be decoded.
#[derive(Debug, thiserror::Error)]
pub enum DecodeError {
    /// Not the JSON of this message.
    #[error("malformed message: {0}")]
    Json(#[from] serde_json::Error),
    /// Another wire version.
    #[error("wire version {found}, expected {WIRE_VERSION}")]
    Version {
        /// The version found.
        found: u32,
    },
}

/// Encodes a state message (compact JSON, fields in declaration order).
pub fn encode_state(m: &StateMessage) -> String {
    // Plain fields into a String cannot fail to serialise (and serde_json writes a non-finite
    // float as null); an empty object rather than a panic should that ever change.
    serde_json::to_string(m).unwrap_or_else(|_| String::from("{}"))
}

/// Decodes a state message, checking its version.
pub fn decode_state(bytes: &[u8]) -> Result<StateMessage, DecodeError> {
    let m: StateMessage = serde_json::from_slice(bytes)?;
    if m.v != WIRE_VERSION {
        return Err(DecodeError::Version { found: m.v });
    }
    Ok(m)
}

/// Encodes a road message.
pub fn encode_road(m: &RoadMessage) -> String {
    serde_json::to_string(m).unwrap_or_else(|_| String::from("{}"))
}

/// Decodes a road message, checking its version.
pub fn decode_road(bytes: &[u8]) -> Result<RoadMessage, DecodeError> {
    let m: RoadMessage = serde_json::from_slice(bytes)?;
    if m.v != WIRE_VERSION {
        return Err(DecodeError::Version { found: m.v });
    }
    Ok(m)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn segment_json_is_pinned() {
        let m = SegmentMessage {
            v: WIRE_VERSION,
            vehicle: "car-1".into(),
            corner: Corner::FR,
            start_m: 300.0,
            end_m: 400.0,
            t_start_s: 36.63,
            t_end_s: 46.31,
            class: Some(WireClass::E),
            gd_n0_m3: Some(3.6e-3),
            waviness: Some(1.995),
            iri_m_per_km: Some(26.8),
            events: 2,
            lat_deg: None,
            lon_deg: None,
            stamp_ns: 1_767_225_600_123_456_789,
            start_lat_deg: Some(45.1875),
            start_lon_deg: Some(5.71875),
            end_lat_deg: None,
            end_lon_deg: None,
        };
        let json = encode_segment(&m);
        assert_eq!(
            json,
            r#"{"v":1,"vehicle":"car-1","corner":"FR","start_m":300.0,"end_m":400.0,"t_start_s":36.63,"t_end_s":46.31,"class":"E","gd_n0_m3":0.0036,"waviness":1.995,"iri_m_per_km":26.8,"events":2,"lat_deg":null,"lon_deg":null,"stamp_ns":1767225600123456789,"start_lat_deg":45.1875,"start_lon_deg":5.71875,"end_lat_deg":null,"end_lon_deg":null}"#
        );
        assert_eq!(decode_segment(json.as_bytes()).unwrap(), m);
        // A sender from before the stamp and the end positions still decodes.
        let old = r#"{"v":1,"vehicle":"car-1","corner":"FR","start_m":300.0,"end_m":400.0,"t_start_s":36.63,"t_end_s":46.31,"class":"E","gd_n0_m3":0.0036,"waviness":1.995,"iri_m_per_km":26.8,"events":2,"lat_deg":null,"lon_deg":null}"#;
        let m_old = decode_segment(old.as_bytes()).unwrap();
        assert_eq!((m_old.stamp_ns, m_old.start_lat_deg), (0, None));
        let other = json.replace(r#""v":1"#, r#""v":2"#);
        assert!(matches!(
            decode_segment(other.as_bytes()),
            Err(DecodeError::Version { found: 2 })
        ));
        assert!(decode_segment(b"{").is_err());
    }

    /// The bytes remote subscribers of the vehicle state parse.
    #[test]
    fn vehicle_json_golden() {
        let state = crate::VehicleState {
            seq: 8000,
            t_s: 40.0,
            v_mps: 13.875,
            distance_m: 555.5,
            gd_n0_m3: 2.56e-4,
            class: 2,
            corners: 0b1111,
            flags: crate::vehicle_flags::CLASS
                | crate::vehicle_flags::REAR_CONFIRMED
                | crate::vehicle_flags::POSITION,
            lat_deg: 45.1875,
            lon_deg: 5.71875,
            ..crate::VehicleState::default()
        };
        let m = VehicleMessage::of_state("car-1", &state, 1_767_225_600_123_456_789);
        let json = encode_vehicle(&m);
        assert_eq!(
            json,
            r#"{"v":1,"vehicle":"car-1","seq":8000,"t_s":40.0,"distance_m":555.5,"speed_mps":13.875,"class":"C","gd_n0_m3":0.000256,"corners":["FL","FR","RL","RR"],"rear_confirmed":true,"stamp_ns":1767225600123456789,"lat_deg":45.1875,"lon_deg":5.71875}"#
        );
        assert_eq!(decode_vehicle(json.as_bytes()).unwrap(), m);
        // A message from before the position fields decodes without a position.
        let old = r#"{"v":1,"vehicle":"car-1","seq":1,"t_s":0.0,"distance_m":0.0,"speed_mps":0.0,"class":null,"gd_n0_m3":null,"corners":[],"rear_confirmed":false,"stamp_ns":0}"#;
        let m_old = decode_vehicle(old.as_bytes()).unwrap();
        assert_eq!((m_old.lat_deg, m_old.lon_deg), (None, None));
        assert!(matches!(
            decode_vehicle(json.replace(r#""v":1"#, r#""v":3"#).as_bytes()),
            Err(DecodeError::Version { found: 3 })
        ));
        // Undecided: class and Gd(n0) are null, whatever the bytes hold.
        let none = crate::VehicleState { flags: 0, ..state };
        let m = VehicleMessage::of_state("car-1", &none, 0);
        assert_eq!((m.class, m.gd_n0_m3, m.rear_confirmed), (None, None, false));
    }

    fn message() -> StateMessage {
        StateMessage {
            v: WIRE_VERSION,
            vehicle: "car-1".into(),
            corner: Corner::RL,
            seq: 4242,
            t_s: 21.205,
            distance_m: 176.7,
            speed_mps: 8.333333333333334,
            class: Some(WireClass::C),
            gd_n0_m3: Some(2.56e-4),
            freq_hz: Some(3.5),
            amplitude_m: Some(0.0042),
            confidence: 0.875,
            status: Status::Ok,
            stamp_ns: 1_767_225_600_123_456_789,
            waviness: Some(2.125),
            event: Some(EventMessage {
                kind: EventKind::Pothole,
                height_m: -0.034,
                length_m: 0.55,
                distance_m: 176.25,
            }),
            m_s_kg: Some(412.5),
            m_us_kg: Some(41.25),
            k_t_n_per_m: Some(205000.0),
            body_accel_bias_mps2: Some(-0.0625),
        }
    }

    /// The bytes remote subscribers parse: change them only with a version bump (or by adding
    /// a field at the end) and say so in the README.
    #[test]
    fn state_json_golden() {
        assert_eq!(
            encode_state(&message()),
            r#"{"v":1,"vehicle":"car-1","corner":"RL","seq":4242,"t_s":21.205,"distance_m":176.7,"speed_mps":8.333333333333334,"class":"C","gd_n0_m3":0.000256,"freq_hz":3.5,"amplitude_m":0.0042,"confidence":0.875,"status":"ok","stamp_ns":1767225600123456789,"waviness":2.125,"event":{"kind":"pothole","height_m":-0.034,"length_m":0.55,"distance_m":176.25},"m_s_kg":412.5,"m_us_kg":41.25,"k_t_n_per_m":205000.0,"body_accel_bias_mps2":-0.0625}"#
        );
    }

    #[test]
    fn state_json_without_decision_golden() {
        let m = StateMessage {
            class: None,
            status: Status::Standing,
            gd_n0_m3: None,
            freq_hz: None,
            confidence: 0.0,
            waviness: None,
            event: None,
            m_s_kg: None,
            m_us_kg: None,
            k_t_n_per_m: None,
            body_accel_bias_mps2: None,
            ..message()
        };
        assert_eq!(
            encode_state(&m),
            r#"{"v":1,"vehicle":"car-1","corner":"RL","seq":4242,"t_s":21.205,"distance_m":176.7,"speed_mps":8.333333333333334,"class":null,"gd_n0_m3":null,"freq_hz":null,"amplitude_m":0.0042,"confidence":0.0,"status":"standing","stamp_ns":1767225600123456789,"waviness":null,"event":null,"m_s_kg":null,"m_us_kg":null,"k_t_n_per_m":null,"body_accel_bias_mps2":null}"#
        );
    }

    #[test]
    fn road_json_golden() {
        let m = RoadMessage {
            v: WIRE_VERSION,
            vehicle: "car-1".into(),
            corner: Corner::FL,
            seq: 7,
            t_s: 0.035,
            z_r_m: Some(-0.00125),
        };
        let text = encode_road(&m);
        assert_eq!(
            text,
            r#"{"v":1,"vehicle":"car-1","corner":"FL","seq":7,"t_s":0.035,"z_r_m":-0.00125}"#
        );
        assert_eq!(decode_road(text.as_bytes()).unwrap(), m);
    }

    #[test]
    fn state_round_trips_and_checks_version() {
        let m = message();
        let text = encode_state(&m);
        assert_eq!(decode_state(text.as_bytes()).unwrap(), m);
        let v2 = text.replace(r#""v":1"#, r#""v":2"#);
        assert!(matches!(
            decode_state(v2.as_bytes()),
            Err(DecodeError::Version { found: 2 })
        ));
        assert!(matches!(
            decode_state(b"{\"v\":1"),
            Err(DecodeError::Json(_))
        ));
        // A message from before `waviness` and `event` decodes with both unknown.
        let old = r#"{"v":1,"vehicle":"car-1","corner":"RL","seq":1,"t_s":0.5,"distance_m":1.0,"speed_mps":2.0,"class":null,"gd_n0_m3":null,"freq_hz":null,"amplitude_m":null,"confidence":0.0,"status":"settling","stamp_ns":0}"#;
        let d = decode_state(old.as_bytes()).unwrap();
        assert_eq!((d.waviness, d.event), (None, None));
        // A sender from before `m_s_kg` still decodes, as "no mass".
        let old = text.replace(r#","m_s_kg":412.5"#, "");
        assert_eq!(decode_state(old.as_bytes()).unwrap().m_s_kg, None);
        // And one from before the wheel, as "no wheel".
        let old = text.replace(
            r#","m_us_kg":41.25,"k_t_n_per_m":205000.0,"body_accel_bias_mps2":-0.0625"#,
            "",
        );
        let d = decode_state(old.as_bytes()).unwrap();
        assert_eq!(
            (d.m_s_kg, d.m_us_kg, d.k_t_n_per_m),
            (Some(412.5), None, None)
        );
        // And one from before the body accelerometer's bias, as "none known".
        let old = text.replace(r#","body_accel_bias_mps2":-0.0625"#, "");
        let d = decode_state(old.as_bytes()).unwrap();
        assert_eq!(
            (d.k_t_n_per_m, d.body_accel_bias_mps2),
            (Some(205000.0), None)
        );
        // A later compatible version may add fields.
        let extra = text.replace(r#""v":1,"#, r#""v":1,"new_field":[1,2],"#);
        assert_eq!(decode_state(extra.as_bytes()).unwrap(), m);
    }

    #[test]
    fn tile_json_golden() {
        let m = TileMessage {
            v: WIRE_VERSION,
            tile: "8b1f9a2b1a2cfff".into(),
            lat_deg: 45.1875,
            lon_deg: 5.71875,
            class: Some(WireClass::C),
            gd_n0_m3: Some(2.56e-4),
            iri_m_per_km: None,
            reports: 12,
            vehicles: 5,
            first_seen_ms: 1_767_225_600_000,
            last_seen_ms: 1_767_225_660_500,
        };
        let json = encode_tile(&m);
        assert_eq!(
            json,
            r#"{"v":1,"tile":"8b1f9a2b1a2cfff","lat_deg":45.1875,"lon_deg":5.71875,"class":"C","gd_n0_m3":0.000256,"iri_m_per_km":null,"reports":12,"vehicles":5,"first_seen_ms":1767225600000,"last_seen_ms":1767225660500}"#
        );
        assert_eq!(decode_tile(json.as_bytes()).unwrap(), m);
        assert!(matches!(
            decode_tile(json.replace(r#""v":1"#, r#""v":2"#).as_bytes()),
            Err(DecodeError::Version { found: 2 })
        ));
    }

    #[test]
    fn keys() {
        assert_eq!(
            tile_key("851f9a23fffffff", "8b1f9a2b1a2cfff"),
            "roadprof/map/851f9a23fffffff/8b1f9a2b1a2cfff"
        );
        assert_eq!(state_key("car-1", Corner::FR), "roadprof/car-1/FR/state");
        assert_eq!(road_key("car-1", Corner::RR), "roadprof/car-1/RR/road");
        assert_eq!(liveliness_key("v"), "roadprof/v/gateway");
        assert_eq!(query_key("v"), "roadprof/v/**");
    }
}
