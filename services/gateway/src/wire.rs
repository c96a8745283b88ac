//! What remote subscribers receive: Zenoh key expressions and the versioned JSON of each message.
//!
//! Keys: `roadprof/<vehicle>/<corner>/state` (a [`StateMessage`] on every class change and at the
//! configured rate), `roadprof/<vehicle>/<corner>/road` (a [`RoadMessage`] per decimated road
//! estimate, off by default), the liveliness token `roadprof/<vehicle>/gateway`, and the
//! queryable `roadprof/<vehicle>/**` answering each corner's latest state.
//!
//! Every message carries `"v": 1` ([`WIRE_VERSION`]). A subscriber checks it; a future
//! incompatible change bumps it. Adding a field is compatible (readers ignore unknown fields), so
//! decoding here does not deny unknown fields. Field order and number formatting are pinned by
//! the golden tests below: [`encode_state`] / [`decode_state`] are the only way in and out.

use roadprof_estimator::iso8608::IsoClass;
use serde::{Deserialize, Serialize};

use crate::model::{Corner, CornerState, RoadPoint, Status};

/// Version of the JSON below.
pub const WIRE_VERSION: u32 = 1;

/// Key of a corner's state publications.
pub fn state_key(vehicle: &str, corner: Corner) -> String {
    format!("roadprof/{vehicle}/{corner}/state")
}

/// Key of a corner's road-estimate publications.
pub fn road_key(vehicle: &str, corner: Corner) -> String {
    format!("roadprof/{vehicle}/{corner}/road")
}

/// Key of the gateway's liveliness token.
pub fn liveliness_key(vehicle: &str) -> String {
    format!("roadprof/{vehicle}/gateway")
}

/// Key expression the gateway's queryable serves.
pub fn query_key(vehicle: &str) -> String {
    format!("roadprof/{vehicle}/**")
}

/// Checks that a vehicle id can be one chunk of a key expression (and a label value).
pub fn valid_vehicle_id(id: &str) -> bool {
    !id.is_empty()
        && id.len() <= 64
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_' || b == b'.')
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
    /// Sample sequence number.
    pub seq: u64,
    /// Drive time, s.
    pub t_s: f64,
    /// Distance driven, m.
    pub distance_m: f64,
    /// Speed, m/s.
    pub speed_mps: f64,
    /// ISO 8608 class `A`–`H`, or `null` while no decision is made.
    pub class: Option<IsoClass>,
    /// Displacement PSD Gd(n0) at n0 = 0.1 cycles/m, m³ (`null` when not finite).
    pub gd_n0_m3: Option<f64>,
    /// Dominant temporal frequency, Hz (`null` when not finite).
    pub freq_hz: Option<f64>,
    /// Road amplitude, m (`null` when not finite).
    pub amplitude_m: Option<f64>,
    /// Confidence of the class, 0..=1.
    pub confidence: f64,
    /// `ok`, `settling`, `standing` or `invalid`.
    pub status: Status,
    /// When the classifier published the state, ns since the Unix epoch (0 = unknown), so a
    /// subscriber can measure delivery latency.
    pub stamp_ns: u64,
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
    /// Sample sequence number.
    pub seq: u64,
    /// Drive time, s.
    pub t_s: f64,
    /// Distance driven, m.
    pub distance_m: f64,
    /// Estimated road height, m (`null` when not valid).
    pub z_r_m: Option<f64>,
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

fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

// JSON has no NaN/inf: a non-finite number would be written as `null` by serde_json anyway, but
// explicitly, so a reader never sees a number that is not one.
fn finite_or_zero(x: f64) -> f64 {
    if x.is_finite() { x } else { 0.0 }
}

impl StateMessage {
    /// The message for a corner's state.
    pub fn from_state(vehicle: &str, s: &CornerState) -> StateMessage {
        StateMessage {
            v: WIRE_VERSION,
            vehicle: vehicle.to_string(),
            corner: s.corner,
            seq: s.seq,
            t_s: finite_or_zero(s.t_s),
            distance_m: finite_or_zero(s.distance_m),
            speed_mps: finite_or_zero(s.speed_mps),
            class: s.class,
            gd_n0_m3: finite(s.gd_n0_m3),
            freq_hz: finite(s.freq_hz),
            amplitude_m: finite(s.amplitude_m),
            confidence: finite_or_zero(s.confidence).clamp(0.0, 1.0),
            status: s.status,
            stamp_ns: s.published_unix_ns,
        }
    }
}

impl RoadMessage {
    /// The message for a road estimate.
    pub fn from_point(vehicle: &str, p: &RoadPoint) -> RoadMessage {
        RoadMessage {
            v: WIRE_VERSION,
            vehicle: vehicle.to_string(),
            corner: p.corner,
            seq: p.seq,
            t_s: finite_or_zero(p.t_s),
            distance_m: finite_or_zero(p.distance_m),
            z_r_m: if p.valid { finite(p.z_r_m) } else { None },
        }
    }
}

/// Encodes a state message (compact JSON, fields in declaration order).
pub fn encode_state(m: &StateMessage) -> String {
    // Serialising plain fields into a String cannot fail; fall back to an empty object rather
    // than panic should that ever change.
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
mod tests {
    use super::*;

    fn state() -> CornerState {
        CornerState {
            corner: Corner::RL,
            seq: 4242,
            t_s: 21.205,
            distance_m: 176.7,
            speed_mps: 8.333333333333334,
            class: Some(IsoClass::C),
            gd_n0_m3: 2.56e-4,
            freq_hz: 3.5,
            amplitude_m: 0.0042,
            confidence: 0.875,
            status: Status::Ok,
            acquired_unix_ns: 1,
            published_unix_ns: 1_767_225_600_123_456_789,
        }
    }

    /// The bytes remote subscribers parse: change them only with a version bump (or by adding a
    /// field at the end) and say so in the README.
    #[test]
    fn state_json_golden() {
        let m = StateMessage::from_state("car-1", &state());
        assert_eq!(
            encode_state(&m),
            r#"{"v":1,"vehicle":"car-1","corner":"RL","seq":4242,"t_s":21.205,"distance_m":176.7,"speed_mps":8.333333333333334,"class":"C","gd_n0_m3":0.000256,"freq_hz":3.5,"amplitude_m":0.0042,"confidence":0.875,"status":"ok","stamp_ns":1767225600123456789}"#
        );
    }

    #[test]
    fn state_json_without_decision_golden() {
        let mut s = state();
        s.class = None;
        s.status = Status::Standing;
        s.gd_n0_m3 = f64::NAN;
        s.freq_hz = f64::INFINITY;
        s.confidence = f64::NAN;
        let m = StateMessage::from_state("car-1", &s);
        assert_eq!(
            encode_state(&m),
            r#"{"v":1,"vehicle":"car-1","corner":"RL","seq":4242,"t_s":21.205,"distance_m":176.7,"speed_mps":8.333333333333334,"class":null,"gd_n0_m3":null,"freq_hz":null,"amplitude_m":0.0042,"confidence":0.0,"status":"standing","stamp_ns":1767225600123456789}"#
        );
    }

    #[test]
    fn road_json_golden() {
        let p = RoadPoint {
            corner: Corner::FL,
            seq: 7,
            t_s: 0.035,
            distance_m: 0.29,
            z_r_m: -0.00125,
            valid: true,
        };
        let m = RoadMessage::from_point("car-1", &p);
        assert_eq!(
            encode_road(&m),
            r#"{"v":1,"vehicle":"car-1","corner":"FL","seq":7,"t_s":0.035,"distance_m":0.29,"z_r_m":-0.00125}"#
        );
        assert_eq!(decode_road(encode_road(&m).as_bytes()).unwrap(), m);
    }

    #[test]
    fn state_round_trips_and_checks_version() {
        let m = StateMessage::from_state("car-1", &state());
        assert_eq!(decode_state(encode_state(&m).as_bytes()).unwrap(), m);
        let v2 = encode_state(&m).replace(r#""v":1"#, r#""v":2"#);
        assert!(matches!(
            decode_state(v2.as_bytes()),
            Err(DecodeError::Version { found: 2 })
        ));
        assert!(matches!(
            decode_state(b"{\"v\":1"),
            Err(DecodeError::Json(_))
        ));
        // A later compatible version may add fields.
        let extra = encode_state(&m).replace(r#""v":1,"#, r#""v":1,"new_field":[1,2],"#);
        assert_eq!(decode_state(extra.as_bytes()).unwrap(), m);
    }

    #[test]
    fn keys() {
        assert_eq!(state_key("car-1", Corner::FR), "roadprof/car-1/FR/state");
        assert_eq!(road_key("car-1", Corner::RR), "roadprof/car-1/RR/road");
        assert_eq!(liveliness_key("v"), "roadprof/v/gateway");
        assert_eq!(query_key("v"), "roadprof/v/**");
        assert!(valid_vehicle_id("car-1_a.b"));
        for bad in ["", "a/b", "a*", "a b", "$x", &"x".repeat(65)] {
            assert!(!valid_vehicle_id(bad), "{bad}");
        }
    }
}
