//! `roadprof-gateway`: Zenoh publications, HTTP metrics/health/state/settings and the live page
//! for one vehicle's pipeline.
//!
//! ```text
//! roadprof-gateway [--config deploy/roadprof.toml] [--vehicle-id ID] [--http ADDR]
//! ```
//!
//! Reads the `[gateway]` section of the config (defaults: HTTP on 127.0.0.1:9650, Zenoh peer
//! listening on tcp/127.0.0.1:7447, scouting off), then serves until SIGINT/SIGTERM.

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use roadprof_gateway::model::{ForwardError, SettingsCommand};
use roadprof_gateway::{Gateway, GatewayConfig};
use tokio::sync::mpsc;

#[derive(Parser)]
#[command(
    name = "roadprof-gateway",
    version,
    about = "roadprof's network edge: Zenoh and HTTP"
)]
struct Args {
    /// Config file (its `[gateway]` section; other sections are ignored).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Vehicle id (overrides `gateway.vehicle_id`).
    #[arg(long)]
    vehicle_id: Option<String>,
    /// HTTP listen address (overrides `gateway.http.listen`).
    #[arg(long)]
    http: Option<SocketAddr>,
    /// Zenoh listen endpoint (overrides `gateway.zenoh.listen`; repeatable).
    #[arg(long)]
    zenoh_listen: Vec<String>,
}

fn main() -> Result<()> {
    let args = Args::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let mut config = match &args.config {
        Some(path) => GatewayConfig::load(path)?,
        None => GatewayConfig::default(),
    };
    if let Some(id) = args.vehicle_id {
        config.vehicle_id = id;
    }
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
    runtime.block_on(run(config))
}

async fn run(config: GatewayConfig) -> Result<()> {
    let (_input_tx, input_rx) = mpsc::channel(4096);
    let (settings_tx, mut settings_rx) = mpsc::channel::<SettingsCommand>(8);
    tokio::spawn(async move {
        while let Some(cmd) = settings_rx.recv().await {
            let err = ForwardError::Unavailable {
                service: "observer",
                reason: "no pipeline link".into(),
            };
            match cmd {
                SettingsCommand::Get { reply } | SettingsCommand::Apply { reply, .. } => {
                    let _ = reply.send(Err(err));
                }
            }
        }
    });
    let gateway = Gateway::start(config, input_rx, settings_tx).await?;
    println!(
        "roadprof-gateway: live page http://{}/",
        gateway.http_addr()
    );
    shutdown_signal().await;
    tracing::info!("stopping");
    gateway.stop().await
}

async fn shutdown_signal() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = ctrl_c => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = ctrl_c.await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = ctrl_c.await;
    }
}
