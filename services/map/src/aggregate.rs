//! What the map knows of one tile, and how a vehicle's segment becomes reports on tiles.
//!
//! A segment (one corner's summary of ~100 m of road) crosses a few tiles; each crossed tile
//! gets one *report* weighted by the length of road the segment covered inside it. A tile keeps
//! all-time counts (reports, distinct vehicles, first and last seen) and the most recent
//! `window` reports, from which its values are drawn robustly: the class by length-weighted
//! vote, Gd(n0) and IRI as length-weighted medians (one wild report cannot move them).

use std::collections::VecDeque;

use roadprof_proto::zenoh::{SegmentMessage, TileMessage, WIRE_VERSION};
use roadprof_proto::{Corner, WireClass};
use serde::{Deserialize, Serialize};

use crate::tiles::{Tile, TileError, cover_path};

/// Recent reports a tile keeps by default.
pub const DEFAULT_WINDOW: usize = 64;

/// Weight of a report placed by its midpoint only (no start/end position): about the length of
/// road a segment's midpoint tile holds, m.
pub const MIDPOINT_WEIGHT_M: f64 = 50.0;

/// The longest segment accepted, m (a vehicle's segments are ~100 m; far longer ones are a
/// sender's fault, and would smear one summary over many tiles).
pub const MAX_SEGMENT_M: f64 = 1_000.0;

/// One report of a segment on a tile.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// Length of the segment inside the tile, m (the report's weight).
    pub weight_m: f64,
    /// Class index 0 (A) … 7 (H), when the segment had one.
    pub class: Option<u8>,
    /// Gd(n0), m³.
    pub gd_n0_m3: Option<f64>,
    /// IRI, m/km.
    pub iri_m_per_km: Option<f64>,
}

/// Everything the map keeps of a tile.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TileState {
    /// Reports counted, all time.
    pub reports: u64,
    /// Distinct vehicles among them, all time.
    pub vehicles: u64,
    /// First report's arrival, ms since the Unix epoch.
    pub first_seen_ms: u64,
    /// Last report's arrival, ms since the Unix epoch.
    pub last_seen_ms: u64,
    /// The most recent reports, oldest first.
    pub recent: VecDeque<Report>,
}

/// A tile's values, drawn from its recent reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Summary {
    /// Class index by length-weighted vote.
    pub class: Option<u8>,
    /// Length-weighted median Gd(n0), m³.
    pub gd_n0_m3: Option<f64>,
    /// Length-weighted median IRI, m/km.
    pub iri_m_per_km: Option<f64>,
}

impl TileState {
    /// Counts a report arriving at `now_ms`; `new_vehicle` when its vehicle had not reported
    /// on this tile before. Keeps at most `window` recent reports.
    pub fn add(&mut self, report: Report, now_ms: u64, new_vehicle: bool, window: usize) {
        if self.reports == 0 {
            self.first_seen_ms = now_ms;
        }
        self.reports += 1;
        self.vehicles += u64::from(new_vehicle);
        self.last_seen_ms = self.last_seen_ms.max(now_ms);
        while self.recent.len() >= window.max(1) {
            self.recent.pop_front();
        }
        self.recent.push_back(report);
    }

    /// The tile's values now.
    pub fn summary(&self) -> Summary {
        let mut votes = [0.0_f64; 8];
        let mut last_class = None;
        for r in &self.recent {
            if let Some(c) = r.class.filter(|&c| c < 8) {
                votes[usize::from(c)] += r.weight_m.max(1e-9);
                last_class = Some(c);
            }
        }
        let best = votes.iter().copied().fold(0.0_f64, f64::max);
        // A tie goes to the most recent report's class when it is among the tied, else to the
        // smoother class (deterministic).
        let class =
            (best > 0.0).then(
                || match last_class.filter(|&c| votes[usize::from(c)] == best) {
                    Some(c) => c,
                    None => votes.iter().position(|&v| v == best).unwrap_or(0) as u8,
                },
            );
        Summary {
            class,
            gd_n0_m3: weighted_median(
                self.recent
                    .iter()
                    .filter_map(|r| r.gd_n0_m3.map(|v| (v, r.weight_m))),
            ),
            iri_m_per_km: weighted_median(
                self.recent
                    .iter()
                    .filter_map(|r| r.iri_m_per_km.map(|v| (v, r.weight_m))),
            ),
        }
    }

    /// The tile as the Zenoh queryable answers it.
    pub fn message(&self, tile: Tile) -> TileMessage {
        let s = self.summary();
        let (lat_deg, lon_deg) = tile.centre();
        TileMessage {
            v: WIRE_VERSION,
            tile: tile.id(),
            lat_deg,
            lon_deg,
            class: s.class.and_then(class_of_index),
            gd_n0_m3: s.gd_n0_m3,
            iri_m_per_km: s.iri_m_per_km,
            reports: self.reports,
            vehicles: self.vehicles,
            first_seen_ms: self.first_seen_ms,
            last_seen_ms: self.last_seen_ms,
        }
    }
}

/// The class of an index 0 (A) … 7 (H).
pub fn class_of_index(i: u8) -> Option<WireClass> {
    WireClass::from_index(usize::from(i))
}

impl Summary {
    /// How far the tile's Gd(n0) lies inside the band of its class, in classes (log4 of
    /// Gd(n0)): the distance to the nearer limit of the band, negative when the Gd(n0) lies
    /// outside it (the vote and the median can disagree). `None` without both.
    ///
    /// Why a map reports it: the errors of vehicles' segments are mostly shared by every
    /// vehicle on the same road (see `docs/fleet.md`), so many reports do not make a tile near
    /// a class limit certain; a tile read 0.2 of a class or more inside its class was right
    /// 98.5–100 % of the time on the synthetic fleet, the others far less often.
    pub fn class_margin(&self) -> Option<f64> {
        roadprof_estimator::IsoClass::from_index(usize::from(self.class?))?.margin(self.gd_n0_m3?)
    }
}

/// Median of `(value, weight)` pairs by weight: the smallest value at which half the total
/// weight is reached (`None` when there are none).
pub fn weighted_median(pairs: impl Iterator<Item = (f64, f64)>) -> Option<f64> {
    let mut v: Vec<(f64, f64)> = pairs
        .filter(|(x, w)| x.is_finite() && w.is_finite())
        .map(|(x, w)| (x, w.max(1e-9)))
        .collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(|a, b| a.0.total_cmp(&b.0));
    let half = v.iter().map(|p| p.1).sum::<f64>() / 2.0;
    let mut acc = 0.0;
    for (x, w) in &v {
        acc += w;
        if acc >= half {
            return Some(*x);
        }
    }
    v.last().map(|p| p.0)
}

/// Why a segment is dropped (each a label of the map's `dropped` counter).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DropReason {
    /// Over the size limit.
    #[error("message of {bytes} bytes is over the {limit}-byte limit")]
    Oversized {
        /// Its size.
        bytes: usize,
        /// The limit.
        limit: usize,
    },
    /// Not the JSON of a segment.
    #[error("malformed segment: {0}")]
    Malformed(String),
    /// Another wire version.
    #[error("segment of wire version {0}, expected {WIRE_VERSION}")]
    Version(u32),
    /// The key's vehicle or corner is not the message's.
    #[error("key {key} carries vehicle {vehicle:?} corner {corner}: published under another id")]
    WrongVehicle {
        /// The key it came on.
        key: String,
        /// The vehicle the message names.
        vehicle: String,
        /// The corner it names.
        corner: String,
    },
    /// No position at all.
    #[error("segment without a position")]
    NoPosition,
    /// A position outside the configured region.
    #[error("position ({lat_deg}, {lon_deg}) is outside the map's region")]
    OutsideRegion {
        /// Latitude, degrees.
        lat_deg: f64,
        /// Longitude, degrees.
        lon_deg: f64,
    },
    /// A value out of its range.
    #[error("field {field} = {value} is out of range ({expected})")]
    BadValue {
        /// The field.
        field: &'static str,
        /// Its value.
        value: f64,
        /// What it should be.
        expected: &'static str,
    },
}

impl DropReason {
    /// The metric label.
    pub fn label(&self) -> &'static str {
        match self {
            DropReason::Oversized { .. } => "oversized",
            DropReason::Malformed(_) => "malformed",
            DropReason::Version(_) => "version",
            DropReason::WrongVehicle { .. } => "wrong_vehicle",
            DropReason::NoPosition => "no_position",
            DropReason::OutsideRegion { .. } => "outside_region",
            DropReason::BadValue { .. } => "bad_value",
        }
    }

    /// Every label, for metrics that show zeros.
    pub const LABELS: [&'static str; 7] = [
        "oversized",
        "malformed",
        "version",
        "wrong_vehicle",
        "no_position",
        "outside_region",
        "bad_value",
    ];
}

/// The region a map accepts positions in: `lon1,lat1,lon2,lat2` (south-west, north-east).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Region {
    /// West edge, degrees.
    pub lon_min: f64,
    /// South edge, degrees.
    pub lat_min: f64,
    /// East edge, degrees.
    pub lon_max: f64,
    /// North edge, degrees.
    pub lat_max: f64,
}

impl Region {
    /// The whole world.
    pub const WORLD: Region = Region {
        lon_min: -180.0,
        lat_min: -90.0,
        lon_max: 180.0,
        lat_max: 90.0,
    };

    /// Parses `lon1,lat1,lon2,lat2` (the GeoJSON bbox order), checking ranges and order.
    pub fn parse(text: &str) -> Result<Region, String> {
        let v: Vec<f64> = text
            .split(',')
            .map(|p| p.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| format!("'{text}' is not four numbers lon1,lat1,lon2,lat2"))?;
        let [lon_min, lat_min, lon_max, lat_max] = v[..] else {
            return Err(format!("'{text}' is not four numbers lon1,lat1,lon2,lat2"));
        };
        let r = Region {
            lon_min,
            lat_min,
            lon_max,
            lat_max,
        };
        r.validate().map(|()| r)
    }

    /// Checks ranges and order.
    pub fn validate(&self) -> Result<(), String> {
        let lon_ok = |x: f64| (-180.0..=180.0).contains(&x);
        let lat_ok = |x: f64| (-90.0..=90.0).contains(&x);
        let in_range = lon_ok(self.lon_min)
            && lon_ok(self.lon_max)
            && lat_ok(self.lat_min)
            && lat_ok(self.lat_max);
        if !in_range {
            return Err(format!(
                "{self:?}: longitudes must be in -180..=180 and latitudes in -90..=90"
            ));
        }
        if self.lon_min > self.lon_max || self.lat_min > self.lat_max {
            return Err(format!(
                "{self:?}: the first corner must be south-west of the second"
            ));
        }
        Ok(())
    }

    /// True when the position is inside (edges included).
    pub fn contains(&self, lat_deg: f64, lon_deg: f64) -> bool {
        (self.lat_min..=self.lat_max).contains(&lat_deg)
            && (self.lon_min..=self.lon_max).contains(&lon_deg)
    }
}

/// The key's `<vehicle>` and `<corner>` of `roadprof/<vehicle>/<corner>/segment`.
pub fn key_parts(key: &str) -> Option<(&str, &str)> {
    let mut parts = key.split('/');
    match (
        parts.next(),
        parts.next(),
        parts.next(),
        parts.next(),
        parts.next(),
    ) {
        (Some("roadprof"), Some(v), Some(c), Some("segment"), None) => Some((v, c)),
        _ => None,
    }
}

/// Checks a segment that arrived on `key` and turns it into reports on the tiles it crossed.
pub fn reports_of(
    key: &str,
    payload: &[u8],
    limit_bytes: usize,
    region: &Region,
) -> Result<(SegmentMessage, Vec<(Tile, Report)>), DropReason> {
    if payload.len() > limit_bytes {
        return Err(DropReason::Oversized {
            bytes: payload.len(),
            limit: limit_bytes,
        });
    }
    let m: SegmentMessage = match roadprof_proto::zenoh::decode_segment(payload) {
        Ok(m) => m,
        Err(roadprof_proto::zenoh::DecodeError::Version { found }) => {
            return Err(DropReason::Version(found));
        }
        Err(e) => return Err(DropReason::Malformed(e.to_string())),
    };
    let wrong = || DropReason::WrongVehicle {
        key: key.to_string(),
        vehicle: m.vehicle.clone(),
        corner: m.corner.name().to_string(),
    };
    match key_parts(key) {
        Some((v, c)) if v == m.vehicle && c == m.corner.name() => {}
        _ => return Err(wrong()),
    }
    let _: Corner = m.corner;
    let length = m.end_m - m.start_m;
    if !(length.is_finite() && length > 0.0 && length <= MAX_SEGMENT_M) {
        return Err(DropReason::BadValue {
            field: "end_m - start_m",
            value: length,
            expected: "0 < length <= 1000 m",
        });
    }
    let check = |field: &'static str, v: Option<f64>, ok: fn(f64) -> bool, expected| match v {
        Some(x) if !ok(x) => Err(DropReason::BadValue {
            field,
            value: x,
            expected,
        }),
        _ => Ok(v),
    };
    let gd = check(
        "gd_n0_m3",
        m.gd_n0_m3,
        |x| x.is_finite() && x > 0.0 && x < 1.0,
        "0 < Gd(n0) < 1 m³",
    )?;
    let iri = check(
        "iri_m_per_km",
        m.iri_m_per_km,
        |x| x.is_finite() && (0.0..=1000.0).contains(&x),
        "0..=1000 m/km",
    )?;
    let class = m.class.map(|c| c.index() as u8);
    let inside = |lat: f64, lon: f64| -> Result<(), DropReason> {
        if !(lat.is_finite() && lon.is_finite()) || Tile::at(lat, lon).is_err() {
            return Err(DropReason::BadValue {
                field: "lat_deg/lon_deg",
                value: if lat.is_finite() { lon } else { lat },
                expected: "a latitude in -90..=90 and a longitude in -180..=180",
            });
        }
        if !region.contains(lat, lon) {
            return Err(DropReason::OutsideRegion {
                lat_deg: lat,
                lon_deg: lon,
            });
        }
        Ok(())
    };
    let report = |weight_m: f64| Report {
        weight_m,
        class,
        gd_n0_m3: gd,
        iri_m_per_km: iri,
    };
    let ends = match (
        m.start_lat_deg,
        m.start_lon_deg,
        m.end_lat_deg,
        m.end_lon_deg,
    ) {
        (Some(a), Some(b), Some(c), Some(d)) => Some(((a, b), (c, d))),
        _ => None,
    };
    let reports = match (ends, m.lat_deg.zip(m.lon_deg)) {
        (Some((start, end)), _) => {
            inside(start.0, start.1)?;
            inside(end.0, end.1)?;
            let span = roadprof_estimator::sim::great_circle_m(start, end);
            // The chord of a road segment is at most its length (plus GNSS error).
            if span > length + 50.0 {
                return Err(DropReason::BadValue {
                    field: "start/end position distance",
                    value: span,
                    expected: "at most the segment's length + 50 m",
                });
            }
            // Through the midpoint when there is one: two legs follow a road round a corner
            // (a junction) far closer than one chord.
            let mid = m.lat_deg.zip(m.lon_deg);
            if let Some((lat, lon)) = mid {
                inside(lat, lon)?;
            }
            let path: Vec<(f64, f64)> = [Some(start), mid, Some(end)]
                .into_iter()
                .flatten()
                .collect();
            cover_path(&path)
                .map_err(tile_error)?
                .into_iter()
                .map(|(t, w)| (t, report(w)))
                .collect()
        }
        (None, Some((lat, lon))) => {
            inside(lat, lon)?;
            let tile = Tile::at(lat, lon).map_err(tile_error)?;
            vec![(tile, report(length.min(MIDPOINT_WEIGHT_M)))]
        }
        (None, None) => return Err(DropReason::NoPosition),
    };
    Ok((m, reports))
}

fn tile_error(e: TileError) -> DropReason {
    DropReason::BadValue {
        field: "position",
        value: f64::NAN,
        expected: match e {
            TileError::Position { .. } => "a valid latitude/longitude",
            TileError::Id(_) => "a tile",
        },
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    use roadprof_proto::zenoh::encode_segment;

    pub(crate) fn segment(vehicle: &str, class: WireClass, iri: f64) -> SegmentMessage {
        SegmentMessage {
            v: WIRE_VERSION,
            vehicle: vehicle.into(),
            corner: Corner::FL,
            start_m: 0.0,
            end_m: 100.0,
            t_start_s: 0.0,
            t_end_s: 7.2,
            class: Some(class),
            gd_n0_m3: Some(2.56e-4),
            waviness: Some(2.0),
            iri_m_per_km: Some(iri),
            events: 0,
            lat_deg: Some(45.18895),
            lon_deg: Some(5.7245),
            stamp_ns: 1,
            start_lat_deg: Some(45.1885),
            start_lon_deg: Some(5.7245),
            end_lat_deg: Some(45.1894),
            end_lon_deg: Some(5.7245),
        }
    }

    #[test]
    fn weighted_median_and_vote() {
        assert_eq!(weighted_median([].into_iter()), None);
        assert_eq!(
            weighted_median([(1.0, 1.0), (100.0, 1.0), (2.0, 1.0)].into_iter()),
            Some(2.0)
        );
        assert_eq!(
            weighted_median([(1.0, 10.0), (5.0, 1.0), (9.0, 1.0)].into_iter()),
            Some(1.0)
        );
        let mut t = TileState::default();
        let r = |class, iri, w| Report {
            weight_m: w,
            class: Some(class),
            gd_n0_m3: None,
            iri_m_per_km: Some(iri),
        };
        t.add(r(2, 3.0, 40.0), 10, true, 4);
        t.add(r(3, 90.0, 5.0), 20, true, 4);
        t.add(r(2, 3.2, 30.0), 30, false, 4);
        let s = t.summary();
        assert_eq!(s.class, Some(2));
        assert_eq!(s.iri_m_per_km, Some(3.0));
        assert_eq!(s.gd_n0_m3, None);
        assert_eq!((t.reports, t.vehicles), (3, 2));
        assert_eq!((t.first_seen_ms, t.last_seen_ms), (10, 30));
        // The window forgets the oldest: a re-surfaced road shows its new class.
        for k in 0..4 {
            t.add(r(1, 2.0, 30.0), 40 + k, false, 4);
        }
        assert_eq!(t.recent.len(), 4);
        assert_eq!(t.summary().class, Some(1));
        assert_eq!(t.reports, 7);
        assert_eq!(
            t.message(Tile::at(45.0, 5.0).unwrap()).class,
            Some(WireClass::B)
        );
    }

    #[test]
    fn a_segment_reports_on_the_tiles_it_crossed() {
        let m = segment("v1", WireClass::C, 4.0);
        let json = encode_segment(&m);
        let (back, reports) = reports_of(
            "roadprof/v1/FL/segment",
            json.as_bytes(),
            4096,
            &Region::WORLD,
        )
        .unwrap();
        assert_eq!(back, m);
        let total: f64 = reports.iter().map(|(_, r)| r.weight_m).sum();
        assert!((total - 100.0).abs() < 1.0, "{total}");
        assert!(reports.len() >= 2);
        // Midpoint only: one tile.
        let mid = SegmentMessage {
            start_lat_deg: None,
            ..m.clone()
        };
        let (_, r) = reports_of(
            "roadprof/v1/FL/segment",
            encode_segment(&mid).as_bytes(),
            4096,
            &Region::WORLD,
        )
        .unwrap();
        assert_eq!(r.len(), 1);
        assert_eq!(r[0].1.weight_m, MIDPOINT_WEIGHT_M);
    }

    #[test]
    fn bad_segments_are_dropped_with_their_reason() {
        let m = segment("v1", WireClass::C, 4.0);
        let ok = encode_segment(&m);
        let key = "roadprof/v1/FL/segment";
        let reason = |key: &str, bytes: &[u8], region: &Region| {
            reports_of(key, bytes, 4096, region).unwrap_err().label()
        };
        assert_eq!(reason(key, &[b' '; 5000], &Region::WORLD), "oversized");
        assert_eq!(reason(key, b"{\"v\":1", &Region::WORLD), "malformed");
        let v2 = ok.replace("\"v\":1", "\"v\":2");
        assert_eq!(reason(key, v2.as_bytes(), &Region::WORLD), "version");
        assert_eq!(
            reason("roadprof/v2/FL/segment", ok.as_bytes(), &Region::WORLD),
            "wrong_vehicle"
        );
        assert_eq!(
            reason("roadprof/v1/RR/segment", ok.as_bytes(), &Region::WORLD),
            "wrong_vehicle"
        );
        let far = Region::parse("0,0,1,1").unwrap();
        assert_eq!(reason(key, ok.as_bytes(), &far), "outside_region");
        let nowhere = SegmentMessage {
            lat_deg: None,
            start_lat_deg: None,
            ..m.clone()
        };
        assert_eq!(
            reason(key, encode_segment(&nowhere).as_bytes(), &Region::WORLD),
            "no_position"
        );
        for bad in [
            SegmentMessage {
                iri_m_per_km: Some(-1.0),
                ..m.clone()
            },
            SegmentMessage {
                gd_n0_m3: Some(0.0),
                ..m.clone()
            },
            SegmentMessage {
                end_m: -5.0,
                ..m.clone()
            },
            SegmentMessage {
                end_lat_deg: Some(46.0),
                ..m.clone()
            },
            SegmentMessage {
                lat_deg: Some(95.0),
                start_lat_deg: None,
                ..m.clone()
            },
        ] {
            assert_eq!(
                reason(key, encode_segment(&bad).as_bytes(), &Region::WORLD),
                "bad_value",
                "{bad:?}"
            );
        }
        // JSON has no NaN: a sender writing one sends something that is not JSON.
        let nan = ok.replace("\"iri_m_per_km\":4.0", "\"iri_m_per_km\":NaN");
        assert_eq!(reason(key, nan.as_bytes(), &Region::WORLD), "malformed");
    }

    #[test]
    fn regions_parse_and_refuse() {
        let r = Region::parse("5.7,45.1,5.8,45.3").unwrap();
        assert!(r.contains(45.2, 5.75) && !r.contains(45.4, 5.75));
        assert!(Region::parse("5.8,45.1,5.7,45.3").is_err());
        assert!(Region::parse("1,2,3").is_err());
        assert!(Region::parse("a,b,c,d").is_err());
        assert!(Region::parse("0,0,190,1").is_err());
    }

    #[test]
    fn the_class_margin_is_the_distance_inside_the_classs_band() {
        use roadprof_estimator::iso8608::gd_at_class_coordinate;
        let margin = |class: u8, k: f64| {
            Summary {
                class: Some(class),
                gd_n0_m3: Some(gd_at_class_coordinate(k)),
                iri_m_per_km: None,
            }
            .class_margin()
            .unwrap()
        };
        // C's band is 1.5..2.5: at its centre half a class from either limit.
        assert!((margin(2, 2.0) - 0.5).abs() < 1e-9);
        assert!((margin(2, 2.4) - 0.1).abs() < 1e-9);
        assert!((margin(2, 1.7) - 0.2).abs() < 1e-9);
        // Voted C with a median Gd(n0) in D: outside its band.
        assert!((margin(2, 2.7) + 0.2).abs() < 1e-9);
        // A has no lower limit, H no upper one.
        assert!((margin(0, -3.0) - 3.5).abs() < 1e-9);
        assert!((margin(7, 9.0) - 2.5).abs() < 1e-9);
        let none = Summary {
            class: Some(2),
            gd_n0_m3: None,
            iri_m_per_km: None,
        };
        assert_eq!(none.class_margin(), None);
    }
}
