//! roadprof's gateway: the only process with network I/O.
//!
//! It subscribes to the pipeline (road states from the classifier, road estimates from the
//! observer, heartbeats from every service) and serves them:
//!
//! - **Zenoh** for remote dashboards: `roadprof/<vehicle>/<corner>/state` on every class change
//!   and at `state_hz` (10 Hz by default), `roadprof/<vehicle>/<corner>/road` decimated to
//!   `road_hz` (off by default), a queryable on `roadprof/<vehicle>/**` answering each corner's
//!   latest state, and the liveliness token `roadprof/<vehicle>/gateway`. The JSON is versioned
//!   (`"v": 1`, [`roadprof_proto::zenoh`]) and pinned by golden tests there.
//! - **HTTP** (axum, `127.0.0.1:9650` by default) for operators: `/metrics`, `/health`,
//!   `/api/v1/state`, `/api/v1/events`, `/api/v1/settings` and the live page `/` ([`http`]).
//!
//! Layers: [`model`] is the input interface (an [`Input`] channel fed by the IPC thread, or by
//! tests); [`hub`] keeps the latest values and decides publications; [`zenoh_io`] and [`http`]
//! are the two network edges; [`settings`] validates live changes with the estimator's own
//! settings types before they are forwarded to observer and classifier.

pub mod cli;
pub mod config;
pub mod http;
pub mod hub;
pub mod ipc_input;
pub mod metrics;
pub mod model;
pub mod page;
pub mod settings;
pub mod testing;
pub mod zenoh_io;

use std::net::SocketAddr;
use std::sync::Arc;

use anyhow::{Context, Result};
use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle;

pub use config::GatewayConfig;
pub use hub::Shared;
pub use model::{Input, SettingsCommand};

/// Capacity of the hub → Zenoh channel (publications are at most a few per corner per tick).
const OUT_CAPACITY: usize = 1024;

/// A running gateway.
#[derive(Debug)]
pub struct Gateway {
    http_addr: SocketAddr,
    shared: Arc<Shared>,
    stop: watch::Sender<bool>,
    http: JoinHandle<std::io::Result<()>>,
    hub: JoinHandle<()>,
    zenoh: zenoh_io::ZenohSide,
}

impl Gateway {
    /// Binds HTTP, opens Zenoh and starts consuming `inputs`; settings requests go to
    /// `settings`.
    pub async fn start(
        vehicle: &str,
        config: GatewayConfig,
        inputs: mpsc::Receiver<Input>,
        settings: mpsc::Sender<SettingsCommand>,
    ) -> Result<Gateway> {
        let listener = tokio::net::TcpListener::bind(config.http.listen)
            .await
            .with_context(|| format!("binding HTTP on {}", config.http.listen))?;
        let http_addr = listener.local_addr().context("HTTP local address")?;
        let shared = Shared::new(vehicle, config, settings);
        let (stop, stop_rx) = watch::channel(false);
        let (out_tx, out_rx) = mpsc::channel(OUT_CAPACITY);
        let zenoh = zenoh_io::start(shared.clone(), out_rx).await?;
        let hub = tokio::spawn(hub::run_hub(
            shared.clone(),
            inputs,
            out_tx,
            stop_rx.clone(),
        ));
        let app = http::app(shared.clone(), stop_rx.clone());
        let mut http_stop = stop_rx;
        let http = tokio::spawn(async move {
            axum::serve(listener, app)
                .with_graceful_shutdown(async move {
                    let _ = http_stop.wait_for(|s| *s).await;
                })
                .await
        });
        tracing::info!(%http_addr, vehicle = shared.vehicle(), "gateway up");
        Ok(Gateway {
            http_addr,
            shared,
            stop,
            http,
            hub,
            zenoh,
        })
    }

    /// The address HTTP listens on (the actual port when the config asked for port 0).
    pub fn http_addr(&self) -> SocketAddr {
        self.http_addr
    }

    /// The shared state (for tests and the binary's status).
    pub fn shared(&self) -> &Arc<Shared> {
        &self.shared
    }

    /// Stops cleanly: HTTP finishes its requests, pending states are published, the liveliness
    /// token is withdrawn and the Zenoh session closed.
    pub async fn stop(self) -> Result<()> {
        let _ = self.stop.send(true);
        let served = self.http.await.context("HTTP task")?;
        self.hub.await.context("hub task")?;
        self.zenoh.stop().await;
        served.context("HTTP server")?;
        Ok(())
    }
}
