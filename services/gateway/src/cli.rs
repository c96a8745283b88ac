//! The `roadprof-gateway` command (also `roadprof service gateway`, which `roadprof up` uses when
//! the binary is not installed beside it).
//!
//! ```text
//! roadprof-gateway [--config deploy/roadprof.toml] [--vehicle-id ID] [--iox-prefix P]
//!                  [--http ADDR] [--zenoh-listen ENDPOINT]...
//! ```
//!
//! Reads the boot configuration (the pipeline's vehicle id and iceoryx2 set-up, and the
//! `[gateway]` section: HTTP on 127.0.0.1:9650, Zenoh peer on tcp/127.0.0.1:7447 with scouting
//! off by default), binds HTTP and opens Zenoh, then subscribes to the pipeline over iceoryx2
//! (its first heartbeat tells `roadprof up` it is ready) and serves until SIGINT/SIGTERM.
//! Exit status: 0 after a clean stop, 2 for a configuration or address problem (not worth
//! restarting), 1 otherwise.

use std::fmt;
use std::net::SocketAddr;

use anyhow::{Context, Result};
use clap::Parser;
use roadprof_service::{BootConfig, CommonArgs};
use tokio::sync::{mpsc, oneshot};
use tracing_subscriber::fmt::format::{FormatEvent, FormatFields, Writer};
use tracing_subscriber::fmt::{FmtContext, FormattedFields};
use tracing_subscriber::registry::LookupSpan;

use crate::{Gateway, GatewayConfig, ipc_input};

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

/// Log lines like the other services': `roadprof-gateway[pid]: [warning: ]message`.
struct ServiceFormat;

impl<S, N> FormatEvent<S, N> for ServiceFormat
where
    S: tracing::Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        ctx: &FmtContext<'_, S, N>,
        mut w: Writer<'_>,
        event: &tracing::Event<'_>,
    ) -> fmt::Result {
        let level = match *event.metadata().level() {
            tracing::Level::ERROR => "error: ",
            tracing::Level::WARN => "warning: ",
            _ => "",
        };
        write!(w, "roadprof-gateway[{}]: {level}", std::process::id())?;
        let target = event.metadata().target();
        if !target.starts_with("roadprof") {
            write!(w, "{target}: ")?;
        }
        if let Some(scope) = ctx.event_scope() {
            for span in scope.from_root() {
                if let Some(f) = span.extensions().get::<FormattedFields<N>>() {
                    write!(w, "{f} ")?;
                }
            }
        }
        ctx.field_format().format_fields(w.by_ref(), event)?;
        writeln!(w)
    }
}

/// A failure and whether restarting could help.
struct Failure {
    error: anyhow::Error,
    permanent: bool,
}

fn permanent(error: anyhow::Error) -> Failure {
    Failure {
        error,
        permanent: true,
    }
}

/// Runs the gateway with `argv` (program name first); returns the exit status.
pub fn cli_main<I: IntoIterator<Item = String>>(argv: I) -> i32 {
    let args = match Args::try_parse_from(argv) {
        Ok(a) => a,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() { 2 } else { 0 };
        }
    };
    let _ = tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("ROADPROF_LOG")
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=error")),
        )
        .event_format(ServiceFormat)
        .with_writer(std::io::stderr)
        .try_init();
    match setup(args).and_then(|(boot, config)| {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .thread_name("roadprof-gateway")
            .enable_all()
            .build()
            .context("starting the async runtime")
            .map_err(permanent)?;
        runtime.block_on(run(boot, config))
    }) {
        Ok(()) => 0,
        Err(f) => {
            tracing::error!("{:#}", f.error);
            if f.permanent { 2 } else { 1 }
        }
    }
}

fn setup(args: Args) -> Result<(BootConfig, GatewayConfig), Failure> {
    let boot = args
        .common
        .load()
        .context("boot configuration")
        .map_err(permanent)?;
    let mut config = GatewayConfig::from_section(boot.gateway.clone()).map_err(permanent)?;
    if let Some(addr) = args.http {
        config.http.listen = addr;
    }
    if !args.zenoh_listen.is_empty() {
        config.zenoh.listen = args.zenoh_listen;
    }
    config.validate().map_err(permanent)?;
    Ok((boot, config))
}

async fn run(boot: BootConfig, config: GatewayConfig) -> Result<(), Failure> {
    let (input_tx, input_rx) = mpsc::channel(INPUT_CAPACITY);
    let (settings_tx, settings_rx) = mpsc::channel(8);
    let (exited_tx, exited_rx) = oneshot::channel::<()>();
    let vehicle = boot.pipeline.vehicle_id.clone();
    let road = config.zenoh.road_hz > 0.0;
    // Network first: a taken port is a configuration problem, reported before `up` hears a
    // heartbeat.
    let gateway = Gateway::start(&vehicle, config, input_rx, settings_tx)
        .await
        .map_err(permanent)?;
    tracing::info!(
        "live page http://{}/ (vehicle {vehicle})",
        gateway.http_addr()
    );
    let input = match ipc_input::spawn(boot, road, input_tx, settings_rx, move || {
        let _ = exited_tx.send(());
    }) {
        Ok(i) => i,
        Err(error) => {
            let _ = gateway.stop().await;
            return Err(Failure {
                error,
                permanent: false,
            });
        }
    };
    tokio::select! {
        _ = shutdown_signal() => {}
        // iceoryx2 caught the signal first (or the input side failed).
        _ = exited_rx => {}
    }
    tracing::info!("stopping");
    // Input first: its last drain reaches the hub, which publishes it before Zenoh closes.
    let input = tokio::task::spawn_blocking(move || input.stop())
        .await
        .map_err(|e| anyhow::anyhow!("input thread: {e}"));
    let stopped = gateway.stop().await;
    input.and_then(|r| r).and(stopped).map_err(|error| Failure {
        error,
        permanent: false,
    })
}

/// Resolves on SIGINT or SIGTERM (the way every network-side process here is stopped).
pub async fn shutdown_signal() {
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
