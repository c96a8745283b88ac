//! The map's HTTP side (axum).
//!
//! | route | answer |
//! |---|---|
//! | `GET /` | the map page (self-contained: no external tiles, scripts or fonts) |
//! | `GET /api/v1/map[?bbox=lon1,lat1,lon2,lat2]` | GeoJSON FeatureCollection, one Feature (the tile's hexagon) per tile |
//! | `GET /api/v1/tiles/{id}` | one tile's [`roadprof_proto::zenoh::TileMessage`] |
//! | `GET /api/v1/stats` | counts, drops by reason, publish → map delay quantiles |
//! | `GET /metrics` | Prometheus/OpenMetrics text |
//! | `GET /health` | 200 while the store writes; 503 after a failed commit |

use std::sync::Arc;

use axum::Router;
use axum::extract::{Path, Query, State};
use axum::http::{StatusCode, header};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::get;
use serde::Deserialize;
use serde_json::{Value, json};

use crate::aggregate::{Region, class_of_index};
use crate::service::Shared;
use crate::tiles::Tile;

/// The page.
const PAGE: &str = include_str!("page.html");

/// Every route over the shared state.
pub fn app(shared: Arc<Shared>) -> Router {
    Router::new()
        .route("/", get(page))
        .route("/api/v1/map", get(map))
        .route("/api/v1/tiles/{id}", get(tile))
        .route("/api/v1/stats", get(stats))
        .route("/metrics", get(metrics))
        .route("/health", get(health))
        .fallback(|| async { error(StatusCode::NOT_FOUND, "no such resource".into()) })
        .with_state(shared)
}

fn error(status: StatusCode, message: String) -> Response {
    (status, axum::Json(json!({ "error": message }))).into_response()
}

async fn page() -> Html<&'static str> {
    Html(PAGE)
}

#[derive(Deserialize)]
struct MapQuery {
    bbox: Option<String>,
}

/// A Unix-epoch millisecond time as RFC 3339 UTC (`2026-12-15T10:12:23.456Z`).
pub fn rfc3339_ms(ms: u64) -> String {
    let t = roadprof_estimator::civil::utc_from_unix_s(ms / 1000);
    format!(
        "{:04}-{:02}-{:02}T{:02}:{:02}:{:02}.{:03}Z",
        t.year,
        t.month,
        t.day,
        t.hour,
        t.minute,
        t.second,
        ms % 1000
    )
}

/// The GeoJSON Feature of one tile.
pub fn feature(tile: Tile, state: &crate::aggregate::TileState) -> Value {
    let s = state.summary();
    let mut ring: Vec<[f64; 2]> = tile
        .boundary()
        .into_iter()
        .map(|(lat, lon)| [lon, lat])
        .collect();
    if let Some(first) = ring.first().copied() {
        ring.push(first);
    }
    json!({
        "type": "Feature",
        "id": tile.id(),
        "geometry": { "type": "Polygon", "coordinates": [ring] },
        "properties": {
            "tile": tile.id(),
            "class": s.class.and_then(class_of_index).map(|c| c.letter().to_string()),
            "gd_n0_m3": s.gd_n0_m3,
            "class_margin": s.class_margin(),
            "iri_m_per_km": s.iri_m_per_km,
            "reports": state.reports,
            "vehicles": state.vehicles,
            "first_seen": rfc3339_ms(state.first_seen_ms),
            "last_seen": rfc3339_ms(state.last_seen_ms),
            "last_seen_ms": state.last_seen_ms,
        }
    })
}

async fn map(State(shared): State<Arc<Shared>>, Query(q): Query<MapQuery>) -> Response {
    let bbox = match q.bbox.as_deref().map(Region::parse) {
        Some(Err(e)) => return error(StatusCode::BAD_REQUEST, format!("bbox: {e}")),
        Some(Ok(r)) => Some(r),
        None => None,
    };
    let mut features: Vec<(Tile, Value)> = shared.with_tiles(|tiles| {
        tiles
            .iter()
            .filter(|(t, _)| {
                let (lat, lon) = t.centre();
                bbox.is_none_or(|b| b.contains(lat, lon))
            })
            .map(|(t, s)| (*t, feature(*t, s)))
            .collect()
    });
    // A stable order: the same map answers the same bytes.
    features.sort_by_key(|(t, _)| *t);
    let body = json!({
        "type": "FeatureCollection",
        "features": features.into_iter().map(|(_, f)| f).collect::<Vec<_>>(),
    });
    (
        [(header::CONTENT_TYPE, "application/geo+json")],
        body.to_string(),
    )
        .into_response()
}

async fn tile(State(shared): State<Arc<Shared>>, Path(id): Path<String>) -> Response {
    let tile = match Tile::parse(&id) {
        Ok(t) => t,
        Err(e) => return error(StatusCode::BAD_REQUEST, e.to_string()),
    };
    match shared.with_tiles(|tiles| tiles.get(&tile).map(|s| s.message(tile))) {
        Some(m) => axum::Json(m).into_response(),
        None => error(StatusCode::NOT_FOUND, format!("no reports on tile {id}")),
    }
}

async fn stats(State(shared): State<Arc<Shared>>) -> axum::Json<Value> {
    axum::Json(shared.stats())
}

async fn metrics(State(shared): State<Arc<Shared>>) -> Response {
    (
        [(
            header::CONTENT_TYPE,
            "application/openmetrics-text; version=1.0.0; charset=utf-8",
        )],
        shared.render_metrics(),
    )
        .into_response()
}

async fn health(State(shared): State<Arc<Shared>>) -> Response {
    let ok = shared.store_ok();
    let body = json!({
        "status": if ok { "ok" } else { "store_failing" },
        "tiles": shared.with_tiles(|t| t.len()),
        "last_commit_ms": shared.last_commit_ms(),
    });
    let status = if ok {
        StatusCode::OK
    } else {
        StatusCode::SERVICE_UNAVAILABLE
    };
    (status, axum::Json(body)).into_response()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rfc3339_dates() {
        assert_eq!(rfc3339_ms(0), "1970-01-01T00:00:00.000Z");
        assert_eq!(rfc3339_ms(1_767_225_600_123), "2026-01-01T00:00:00.123Z");
        assert_eq!(rfc3339_ms(951_782_400_000), "2000-02-29T00:00:00.000Z");
    }
}
