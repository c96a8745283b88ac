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
