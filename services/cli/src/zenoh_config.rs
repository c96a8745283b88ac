//! `roadprof zenoh-config`: writes the Zenoh configurations of a deployment (a router's with
//! TLS, client certificates and per-vehicle access control; a vehicle's, map's or dashboard's
//! client configuration), `roadprof_map::deploy` on the command line.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, Subcommand, ValueEnum};
use roadprof_map::deploy::{self, ClientRole, RouterPlan, TlsFiles};

#[derive(Args)]
pub struct ZenohConfigArgs {
    #[command(subcommand)]
    pub what: ZenohConfigCommand,
}

#[derive(Subcommand)]
pub enum ZenohConfigCommand {
    /// A router's configuration: TLS listeners, client certificates required, access control
    /// (default deny; each vehicle puts only under its own id; maps read segments and serve
    /// tiles; dashboards only read).
    Router(RouterConfigArgs),
    /// A client's configuration (vehicle, map or dashboard): TLS to the routers with its
    /// certificate.
    Client(ClientConfigArgs),
}

/// The TLS files a configuration names (paths as the Zenoh node will open them).
#[derive(Args)]
pub struct TlsArgs {
    /// The fleet CA's certificate (PEM).
    #[arg(long, value_name = "FILE")]
    pub ca: String,
    /// This node's certificate (PEM).
    #[arg(long, value_name = "FILE")]
    pub cert: String,
    /// This node's private key (PEM).
    #[arg(long, value_name = "FILE")]
    pub key: String,
}

impl TlsArgs {
    fn files(&self) -> TlsFiles {
        TlsFiles {
            ca: self.ca.clone(),
            certificate: self.cert.clone(),
            private_key: self.key.clone(),
        }
    }
}

#[derive(Args)]
pub struct RouterConfigArgs {
    /// TLS endpoint to listen on, e.g. `tls/0.0.0.0:7447` (repeatable).
    #[arg(long, value_name = "ENDPOINT", required = true)]
    pub listen: Vec<String>,
    /// Another router of the mesh to connect to, e.g. `tls/router-b.example:7447` (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    #[command(flatten)]
    pub tls: TlsArgs,
    /// File of vehicle ids, one a line (`#` comments); each is its certificate's common name.
    #[arg(long, value_name = "FILE")]
    pub vehicles: Option<PathBuf>,
    /// A vehicle id (repeatable; added to `--vehicles`).
    #[arg(long = "vehicle", value_name = "ID")]
    pub vehicle: Vec<String>,
    /// Common name of a map service's certificate (repeatable).
    #[arg(long = "map-cn", value_name = "CN")]
    pub map_cn: Vec<String>,
    /// Common name of a dashboard's certificate (repeatable).
    #[arg(long = "dashboard-cn", value_name = "CN")]
    pub dashboard_cn: Vec<String>,
    /// Common name of another router's certificate, trusted with everything (repeatable).
    #[arg(long = "router-cn", value_name = "CN")]
    pub router_cn: Vec<String>,
    /// Write here instead of standard output.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
}

/// A client's role.
#[derive(Clone, Copy, ValueEnum)]
pub enum Role {
    /// A vehicle's gateway or the fleet simulator.
    Vehicle,
    /// A map service.
    Map,
    /// A dashboard.
    Dashboard,
}

#[derive(Args)]
pub struct ClientConfigArgs {
    /// What the client is.
    #[arg(long, value_enum)]
    pub role: Role,
    /// A router to connect to, e.g. `tls/router.example:7447` (repeatable; the first that
    /// answers is used).
    #[arg(long, value_name = "ENDPOINT", required = true)]
    pub connect: Vec<String>,
    #[command(flatten)]
    pub tls: TlsArgs,
    /// Write here instead of standard output.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
}

/// Writes `text` to `out`, or to standard output.
fn emit(text: &str, out: Option<&PathBuf>) -> Result<()> {
    match out {
        Some(path) => std::fs::write(path, text).with_context(|| format!("{}", path.display())),
        None => {
            print!("{text}");
            Ok(())
        }
    }
}

/// `roadprof zenoh-config`.
pub fn cmd_zenoh_config(args: &ZenohConfigArgs) -> Result<()> {
    match &args.what {
        ZenohConfigCommand::Router(a) => {
            let mut vehicles = match &a.vehicles {
                Some(path) => {
                    let text = std::fs::read_to_string(path)
                        .with_context(|| format!("vehicle list {}", path.display()))?;
                    deploy::parse_vehicle_list(&text)
                        .with_context(|| format!("vehicle list {}", path.display()))?
                }
                None => Vec::new(),
            };
            vehicles.extend(a.vehicle.iter().cloned());
            let plan = RouterPlan {
                listen: a.listen.clone(),
                connect: a.connect.clone(),
                tls: a.tls.files(),
                vehicles,
                maps: a.map_cn.clone(),
                dashboards: a.dashboard_cn.clone(),
                routers: a.router_cn.clone(),
            };
            emit(&deploy::router_config(&plan)?, a.out.as_ref())
        }
        ZenohConfigCommand::Client(a) => {
            let role = match a.role {
                Role::Vehicle => ClientRole::Vehicle,
                Role::Map => ClientRole::Map,
                Role::Dashboard => ClientRole::Dashboard,
            };
            emit(
                &deploy::client_config(role, &a.connect, &a.tls.files())?,
                a.out.as_ref(),
            )
        }
    }
}
