//! The network's truth per map tile, and its export for an outside scorer.
//!
//! Every leg of every road's polyline is cut into the tiles it crosses
//! ([`roadprof_map::tiles::cover`]); a tile's true class is the length-weighted majority class of
//! the road inside it, its true IRI the length-weighted IRI (tiles at a junction hold several
//! roads).

use std::collections::BTreeMap;
use std::path::Path;

use roadprof_estimator::IsoClass;
use roadprof_map::tiles::{Tile, cover};
use serde_json::{Value, json};

use crate::FleetError;
use crate::network::Network;

/// The truth of one tile.
#[derive(Debug, Clone, PartialEq)]
pub struct TileTruth {
    /// Length-weighted majority class of the road inside the tile.
    pub class: IsoClass,
    /// Length-weighted IRI, m/km.
    pub iri_m_per_km: f64,
    /// Length of road inside the tile, m.
    pub length_m: f64,
    /// Share of that length of the majority class (1 = one class only).
    pub class_share: f64,
    /// Roads inside the tile.
    pub roads: Vec<usize>,
}

/// The truth of every tile the network crosses, by tile.
pub fn tile_truth(network: &Network) -> Result<BTreeMap<Tile, TileTruth>, FleetError> {
    // Per tile: length per class, length × IRI, total length, roads.
    let mut acc: BTreeMap<Tile, ([f64; 8], f64, f64, Vec<usize>)> = BTreeMap::new();
    for road in &network.roads {
        for w in road.points.windows(2) {
            let tiles = cover(w[0], w[1])
                .map_err(|e| FleetError::Network(format!("road {} tiles: {e}", road.id)))?;
            for (tile, len) in tiles {
                let e = acc.entry(tile).or_insert(([0.0; 8], 0.0, 0.0, Vec::new()));
                e.0[road.class.index()] += len;
                e.1 += len * road.iri_m_per_km;
                e.2 += len;
                if !e.3.contains(&road.id) {
                    e.3.push(road.id);
                }
            }
        }
    }
    Ok(acc
        .into_iter()
        .filter(|(_, (_, _, total, _))| *total > 0.0)
        .map(|(tile, (by_class, iri, total, roads))| {
            let mut best = 0;
            for k in 1..8 {
                if by_class[k] > by_class[best] {
                    best = k;
                }
            }
            let truth = TileTruth {
                class: IsoClass::from_index(best).unwrap_or(IsoClass::C),
                iri_m_per_km: iri / total,
                length_m: total,
                class_share: by_class[best] / total,
                roads,
            };
            (tile, truth)
        })
        .collect())
}

/// The network and its tile truth as one GeoJSON FeatureCollection: a `LineString` per road
/// (`properties.kind = "road"`: `road`, `class`, `gd_n0_m3`, `waviness`, `iri_m_per_km`,
/// `length_m`) and a `Polygon` per tile (`properties.kind = "tile"`: `tile` (H3 id), `class`,
/// `iri_m_per_km`, `length_m`, `class_share`, `roads`). Coordinates are `[lon, lat]`.
pub fn truth_geojson(network: &Network) -> Result<Value, FleetError> {
    let mut features = Vec::new();
    for r in &network.roads {
        features.push(json!({
            "type": "Feature",
            "geometry": {
                "type": "LineString",
                "coordinates": r.points.iter().map(|p| [p.1, p.0]).collect::<Vec<_>>(),
            },
            "properties": {
                "kind": "road",
                "road": r.id,
                "class": r.class.letter().to_string(),
                "gd_n0_m3": r.gd_n0_m3,
                "waviness": r.waviness,
                "iri_m_per_km": r.iri_m_per_km,
                "length_m": r.length_m(),
            },
        }));
    }
    for (tile, t) in tile_truth(network)? {
        let mut ring: Vec<[f64; 2]> = tile.boundary().iter().map(|p| [p.1, p.0]).collect();
        if let Some(first) = ring.first().copied() {
            ring.push(first);
        }
        features.push(json!({
            "type": "Feature",
            "geometry": {"type": "Polygon", "coordinates": [ring]},
            "properties": {
                "kind": "tile",
                "tile": tile.id(),
                "class": t.class.letter().to_string(),
                "iri_m_per_km": t.iri_m_per_km,
                "length_m": t.length_m,
                "class_share": t.class_share,
                "roads": t.roads,
            },
        }));
    }
    Ok(json!({
        "type": "FeatureCollection",
        "seed": network.seed,
        "features": features,
    }))
}

/// Writes [`truth_geojson`] to `path`.
pub fn write_truth(network: &Network, path: &Path) -> Result<(), FleetError> {
    let doc = truth_geojson(network)?;
    let text = serde_json::to_string(&doc)
        .map_err(|e| FleetError::Io(format!("truth {}: {e}", path.display())))?;
    std::fs::write(path, text).map_err(|e| FleetError::Io(format!("truth {}: {e}", path.display())))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::network::NetworkSpec;

    #[test]
    fn every_road_metre_is_in_a_tile() {
        let net = Network::generate(&NetworkSpec::default()).unwrap();
        let truth = tile_truth(&net).unwrap();
        let total: f64 = truth.values().map(|t| t.length_m).sum();
        assert!((total - net.length_m()).abs() < 1e-6 * net.length_m());
        // ≈ 50 m tiles: a few hundred of them on ≈ 22 km of road.
        assert!(truth.len() > 300, "{} tiles", truth.len());
        let mixed = truth.values().filter(|t| t.roads.len() > 1).count();
        assert!(mixed < truth.len() / 5, "{mixed} shared tiles");
        let doc = truth_geojson(&net).unwrap();
        let features = doc["features"].as_array().unwrap();
        assert_eq!(features.len(), net.roads.len() + truth.len());
        let dir = std::env::temp_dir().join(format!("roadprof-fleet-truth-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("truth.json");
        write_truth(&net, &path).unwrap();
        let back: Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        assert_eq!(back, doc);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
