//! The fleet roughness map: every vehicle's road segments (arriving over Zenoh) matched to
//! road tiles of about 50 m, aggregated robustly per tile and kept in a store that survives a
//! crash, served as GeoJSON, a page, metrics and a Zenoh queryable.
//!
//! [`tiles`] is the grid, [`aggregate`] what a tile knows and how a segment reports on tiles,
//! [`store`] the transactional store, [`service`] the running map (Zenoh in, writer, the
//! queryable), [`http`] the web side, [`config`] the `[map]` settings and [`link`] how every
//! fleet process joins Zenoh (and the router process).

pub mod aggregate;
pub mod config;
pub mod http;
pub mod link;
pub mod service;
pub mod store;
pub mod tiles;

use std::sync::Arc;

use anyhow::Context;

pub use config::MapConfig;

/// Runs the map until SIGINT or SIGTERM (`roadprof map`): opens and checks the store, joins
/// Zenoh, serves HTTP; on the signal, commits what it holds and closes.
pub async fn run(config: MapConfig) -> anyhow::Result<()> {
    config.validate()?;
    let (store, contents) = store::Store::open(&config.store)?;
    tracing::info!(
        tiles = contents.tiles.len(),
        segments = contents.segments,
        "store {} opened",
        config.store.display()
    );
    let zenoh_config = link::Link {
        mode: config.mode.clone(),
        listen: config.listen.clone(),
        connect: config.connect.clone(),
    }
    .config(config.zenoh_config.as_deref())?;
    let listener = tokio::net::TcpListener::bind(&config.http)
        .await
        .with_context(|| format!("binding HTTP on {}", config.http))?;
    let addr = listener.local_addr().context("HTTP address")?;
    let shared = Arc::new(service::Shared::new(
        config,
        contents.tiles,
        contents.segments,
    )?);
    let running = {
        let shared = shared.clone();
        tokio::task::spawn_blocking(move || service::start(shared, store, zenoh_config))
            .await
            .context("starting the map")??
    };
    // The line tests and scripts wait for.
    eprintln!("map listening on http://{addr}");
    let served = axum::serve(listener, http::app(shared))
        .with_graceful_shutdown(roadprof_gateway::cli::shutdown_signal())
        .await
        .context("HTTP server");
    tracing::info!("stopping");
    let stopped = tokio::task::spawn_blocking(move || running.stop())
        .await
        .context("stopping the map")?;
    served.and(stopped)
}
