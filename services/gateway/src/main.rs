//! `roadprof-gateway`: Zenoh publications, HTTP metrics/health/state/settings and the live page
//! for one vehicle's pipeline.
//!
//! ```text
//! roadprof-gateway [--config deploy/roadprof.toml] [--vehicle-id ID] [--iox-prefix P]
//!                  [--http ADDR] [--zenoh-listen ENDPOINT]...
//! ```
//!
//! Reads the boot configuration (the pipeline's vehicle id and iceoryx2 set-up, and the
//! `[gateway]` section: HTTP on 127.0.0.1:9650, Zenoh peer on tcp/127.0.0.1:7447 with scouting
//! off by default), subscribes to the pipeline over iceoryx2 and serves until SIGINT/SIGTERM.
//! `roadprof up` starts it with the other services.

use std::net::SocketAddr;

use anyhow::{Context, Result};
use clap::Parser;
use roadprof_gateway::{Gateway, GatewayConfig, ipc_input};
use roadprof_service::CommonArgs;
use tokio::sync::{mpsc, oneshot};

#[derive(Parser)]
#[command(
    name = "roadprof-gateway",
    version,
    about = "roadprof's network edge: Zenoh publications and HTTP (metrics, health, state, settings, live page)"
)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// HTTP listen address (overrides `gateway.http.listen`).
    #[arg(long)]
    http: Option<SocketAddr>,
    /// Zenoh listen endpoint (overrides `gateway.zenoh.listen`; repeatable).
    #[arg(long)]
    zenoh_listen: Vec<String>,
}

/// Capacity of the input channel: a second of 4 corners × 1 kHz of states.
const INPUT_CAPACITY: usize = 4096;

fn main() -> Result<()> {
    let args = Args::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let boot = args.common.load().context("boot configuration")?;
    let mut config = GatewayConfig::from_section(boot.gateway.clone())?;
    if let Some(addr) = args.http {
        config.http.listen = addr;
    }
    if !args.zenoh_listen.is_empty() {
        config.zenoh.listen = args.zenoh_listen;
    }
    config.validate()?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    runtime.block_on(run(boot, config))
}

async fn run(boot: roadprof_service::BootConfig, config: GatewayConfig) -> Result<()> {
    let (input_tx, input_rx) = mpsc::channel(INPUT_CAPACITY);
    let (settings_tx, settings_rx) = mpsc::channel(8);
    let (exited_tx, exited_rx) = oneshot::channel::<()>();
    let vehicle = boot.pipeline.vehicle_id.clone();
    let road = config.zenoh.road_hz > 0.0;
    let input = ipc_input::spawn(boot, road, input_tx, settings_rx, move || {
        let _ = exited_tx.send(());
    })?;
    let gateway = Gateway::start(&vehicle, config, input_rx, settings_tx).await?;
    // The one line `roadprof up` and users look for.
    println!(
        "roadprof-gateway: live page http://{}/ (vehicle {vehicle})",
        gateway.http_addr()
    );
    tokio::select! {
        _ = shutdown_signal() => {}
        // iceoryx2 caught the signal first (or the input side failed).
        _ = exited_rx => {}
    }
    tracing::info!("stopping");
    let stopped = gateway.stop().await;
    let input = tokio::task::spawn_blocking(move || input.stop())
        .await
        .context("input thread")?;
    stopped.and(input)
}

async fn shutdown_signal() {
    use tokio::signal::unix::{SignalKind, signal};
    match signal(SignalKind::terminate()) {
        Ok(mut term) => {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = term.recv() => {}
            }
        }
        Err(_) => {
            let _ = tokio::signal::ctrl_c().await;
        }
    }
}
