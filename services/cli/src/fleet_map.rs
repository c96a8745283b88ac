//! `roadprof router` (and, with the fleet map, `map` and `fleet`): the network-side processes
//! of a fleet, each a thin wiring of `roadprof-map` to the command line.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use roadprof_map::link::Link;

/// How a process joins Zenoh (shared by every fleet command).
#[derive(Args, Debug, Clone)]
pub struct LinkArgs {
    /// Zenoh configuration file (JSON5: TLS, access control, …); the flags below go on top.
    #[arg(long = "zenoh-config", value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Endpoint to listen on, e.g. `tcp/127.0.0.1:7447` (repeatable).
    #[arg(long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Endpoint to connect to, e.g. a router's `tcp/127.0.0.1:7447` (repeatable).
    #[arg(long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
}

impl LinkArgs {
    /// The Zenoh configuration in `mode`.
    pub fn config(&self, mode: &str) -> Result<zenoh::Config> {
        Link {
            mode: mode.to_string(),
            listen: self.listen.clone(),
            connect: self.connect.clone(),
        }
        .config(self.zenoh_config.as_deref())
        .map_err(anyhow::Error::from)
    }
}

#[derive(Args)]
pub struct RouterArgs {
    #[command(flatten)]
    pub link: LinkArgs,
}

/// A runtime for one network-side command.
fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("tokio runtime")
}

/// `roadprof router`.
pub fn cmd_router(args: &RouterArgs) -> Result<()> {
    let config = args.link.config("router")?;
    runtime()?.block_on(roadprof_map::link::run_router(config))
}

/// `roadprof map`: every `[map]` key of `--config` can be overridden by its flag.
#[derive(Args)]
pub struct MapArgs {
    /// roadprof TOML file whose `[map]` section holds the settings (defaults without it).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// HTTP address (map page, GeoJSON, stats, metrics, health), e.g. `127.0.0.1:9660`.
    #[arg(long)]
    pub http: Option<String>,
    /// Store directory (created when missing; holds `map.redb`).
    #[arg(long)]
    pub store: Option<PathBuf>,
    /// The tiles this instance keeps and answers: `roadprof/map/**`, or one region's
    /// `roadprof/map/<region>/**` when several instances split the map.
    #[arg(long, value_name = "KEYEXPR")]
    pub tiles: Option<String>,
    /// Positions accepted, `lon1,lat1,lon2,lat2`.
    #[arg(long)]
    pub region: Option<String>,
    /// Recent reports per tile its values are drawn from.
    #[arg(long)]
    pub window: Option<usize>,
    /// Largest segment message accepted, bytes.
    #[arg(long)]
    pub max_message_bytes: Option<usize>,
    /// Longest a segment waits to be committed with others, ms.
    #[arg(long)]
    pub batch_ms: Option<u64>,
    /// Zenoh mode: `peer` or `client`.
    #[arg(long)]
    pub mode: Option<String>,
    #[command(flatten)]
    pub link: LinkArgs,
}

impl MapArgs {
    /// The effective settings: the file's `[map]`, then the flags.
    pub fn config(&self) -> Result<roadprof_map::MapConfig> {
        let mut c = match &self.config {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("reading {}", path.display()))?;
                roadprof_map::MapConfig::from_toml_str(&text)
                    .with_context(|| format!("in {}", path.display()))?
            }
            None => roadprof_map::MapConfig::default(),
        };
        if let Some(v) = &self.http {
            c.http = v.clone();
        }
        if let Some(v) = &self.store {
            c.store = v.clone();
        }
        if let Some(v) = &self.tiles {
            c.tiles = v.clone();
        }
        if let Some(v) = &self.region {
            c.region = v.clone();
        }
        if let Some(v) = self.window {
            c.window = v;
        }
        if let Some(v) = self.max_message_bytes {
            c.max_message_bytes = v;
        }
        if let Some(v) = self.batch_ms {
            c.batch_ms = v;
        }
        if let Some(v) = &self.mode {
            c.mode = v.clone();
        }
        if !self.link.listen.is_empty() {
            c.listen = self.link.listen.clone();
        }
        if !self.link.connect.is_empty() {
            c.connect = self.link.connect.clone();
        }
        if self.link.zenoh_config.is_some() {
            c.zenoh_config = self.link.zenoh_config.clone();
        }
        c.validate()?;
        Ok(c)
    }
}

/// `roadprof map`.
pub fn cmd_map(args: &MapArgs) -> Result<()> {
    let config = args.config()?;
    init_logging();
    runtime()?.block_on(roadprof_map::run(config))
}

/// Log lines to standard error (`RUST_LOG` filters; `info` by default).
fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}
