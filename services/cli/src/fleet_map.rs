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

/// `roadprof fleet`: what fleet to run and where to publish.
#[derive(Args)]
pub struct FleetArgs {
    /// Number of vehicles (ids `<prefix>0001`, `<prefix>0002`, …).
    #[arg(long, default_value_t = 10)]
    pub vehicles: usize,
    /// How long the vehicles drive, s of wall clock (after every session is open).
    #[arg(long, default_value_t = 60.0)]
    pub duration: f64,
    /// Seed of the road network and of the vehicles (starts, speeds, turns, errors).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Prefix of the vehicle ids.
    #[arg(long = "id-prefix", default_value = "v", value_name = "P")]
    pub id_prefix: String,
    /// Write the network and its truth per tile here (GeoJSON FeatureCollection).
    #[arg(long, value_name = "FILE")]
    pub truth: Option<PathBuf>,
    /// Per-vehicle TLS client certificates: vehicle `<id>` uses `DIR/<id>/cert.pem` and
    /// `DIR/<id>/key.pem` (set as `transport/link/tls/connect_certificate` and
    /// `connect_private_key` on top of --zenoh-config, which holds the root CA).
    #[arg(long = "vehicle-certs", value_name = "DIR")]
    pub vehicle_certs: Option<PathBuf>,
    /// Zenoh sessions to share among the vehicles (default: one per vehicle, as real cars).
    /// Fewer only to load a map beyond what one process can open; not with --vehicle-certs.
    #[arg(long, value_name = "K")]
    pub sessions: Option<usize>,
    /// Seconds between progress lines (0 = none).
    #[arg(long, default_value_t = 10.0)]
    pub progress: f64,
    #[command(flatten)]
    pub link: LinkArgs,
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

/// A vehicle's configuration: `base` with its own TLS client certificate from `certs`.
fn vehicle_config(
    base: &zenoh::Config,
    certs: Option<&std::path::Path>,
    id: &str,
) -> Result<zenoh::Config> {
    let mut config = base.clone();
    if let Some(dir) = certs {
        for (field, file) in [
            ("transport/link/tls/connect_certificate", "cert.pem"),
            ("transport/link/tls/connect_private_key", "key.pem"),
        ] {
            let path = dir.join(id).join(file);
            if !path.is_file() {
                anyhow::bail!("vehicle {id}: no {} (from --vehicle-certs)", path.display());
            }
            let value = serde_json::to_string(&path.display().to_string())?;
            config
                .insert_json5(field, &value)
                .map_err(|e| anyhow::anyhow!("vehicle {id}: zenoh {field} = {value}: {e}"))?;
        }
    }
    Ok(config)
}

/// `roadprof fleet`.
pub fn cmd_fleet(args: &FleetArgs) -> Result<()> {
    use std::sync::Arc;
    use std::sync::atomic::Ordering;

    if !(args.duration.is_finite() && args.duration > 0.0 && args.duration <= 7.0 * 86_400.0) {
        anyhow::bail!("--duration {}: need 0 < s ≤ one week", args.duration);
    }
    if args.vehicles == 0 || args.vehicles > 100_000 {
        anyhow::bail!("--vehicles {}: need 1..=100000", args.vehicles);
    }
    if args.sessions.is_some_and(|k| k != args.vehicles) && args.vehicle_certs.is_some() {
        anyhow::bail!("--sessions with --vehicle-certs: a shared session has one certificate");
    }
    if args.link.connect.is_empty() && args.link.zenoh_config.is_none() {
        anyhow::bail!("give --connect ENDPOINT (a router's) or --zenoh-config FILE");
    }
    let spec = roadprof_fleet::NetworkSpec {
        seed: args.seed,
        ..roadprof_fleet::NetworkSpec::default()
    };
    let network = Arc::new(roadprof_fleet::Network::generate(&spec)?);
    let tiles = roadprof_fleet::tile_truth(&network)?;
    println!(
        "network seed {}: {} roads, {} junctions, {:.1} km, {} tiles",
        args.seed,
        network.roads.len(),
        network.junctions.len(),
        network.length_m() / 1000.0,
        tiles.len()
    );
    if let Some(path) = &args.truth {
        roadprof_fleet::write_truth(&network, path)?;
        println!("truth written to {}", path.display());
    }
    let options = roadprof_fleet::FleetOptions {
        vehicles: args.vehicles,
        duration: std::time::Duration::from_secs_f64(args.duration),
        seed: args.seed,
        id_prefix: args.id_prefix.clone(),
        sessions: args.sessions,
        ..roadprof_fleet::FleetOptions::default()
    };
    let base = args.link.config("client")?;
    let certs = args.vehicle_certs.clone();
    // Check every vehicle's certificate before opening anything.
    let configs: Vec<zenoh::Config> = options
        .vehicle_ids()
        .iter()
        .take(
            args.sessions
                .unwrap_or(args.vehicles)
                .clamp(1, args.vehicles),
        )
        .map(|id| vehicle_config(&base, certs.as_deref(), id))
        .collect::<Result<_>>()?;
    let progress = Arc::new(roadprof_fleet::Progress::default());
    let rt = runtime()?;
    let report = rt.block_on(async {
        let ticker = {
            let progress = progress.clone();
            let every = args.progress;
            tokio::spawn(async move {
                if !(every.is_finite() && every > 0.0) {
                    return;
                }
                let t0 = std::time::Instant::now();
                let mut last = 0u64;
                let mut interval = tokio::time::interval(std::time::Duration::from_secs_f64(every));
                interval.tick().await;
                loop {
                    interval.tick().await;
                    let n = progress.published.load(Ordering::Relaxed);
                    println!(
                        "fleet: {:.0} s, {n} messages published ({:.1}/s), {} failed",
                        t0.elapsed().as_secs_f64(),
                        (n - last) as f64 / every,
                        progress.failed.load(Ordering::Relaxed)
                    );
                    last = n;
                }
            })
        };
        let r = roadprof_fleet::run_fleet(
            network.clone(),
            &options,
            |k, _| Ok(configs[k].clone()),
            progress.clone(),
        )
        .await;
        ticker.abort();
        r
    })?;
    for v in &report.vehicles {
        println!(
            "vehicle {}: {} segments, {} messages published, {} failed, {:.2} km",
            v.id,
            v.segments,
            v.published,
            v.failed,
            v.odometer_m / 1000.0
        );
    }
    println!(
        "fleet: {} vehicles on {} sessions (opened in {:.1} s), {} segments, {} messages \
         published, {} failed, over {:.1} s",
        report.vehicles.len(),
        report.sessions,
        report.open_s,
        report.segments(),
        report.published(),
        report.failed(),
        report.drive_s
    );
    Ok(())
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

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn vehicle_certificates_go_into_the_tls_connect_fields() {
        let dir = std::env::temp_dir().join(format!("roadprof-fleet-certs-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("v0001")).unwrap();
        std::fs::write(dir.join("v0001/cert.pem"), "x").unwrap();
        std::fs::write(dir.join("v0001/key.pem"), "x").unwrap();
        let base = Link {
            mode: "client".into(),
            listen: vec![],
            connect: vec!["tls/127.0.0.1:7447".into()],
        }
        .config(None)
        .unwrap();
        let c = vehicle_config(&base, Some(&dir), "v0001").unwrap();
        let cert = c
            .get_json("transport/link/tls/connect_certificate")
            .unwrap();
        let key = c
            .get_json("transport/link/tls/connect_private_key")
            .unwrap();
        assert!(cert.contains("v0001/cert.pem"), "{cert}");
        assert!(key.contains("v0001/key.pem"), "{key}");
        let missing = vehicle_config(&base, Some(&dir), "v0002").unwrap_err();
        assert!(missing.to_string().contains("v0002/cert.pem"), "{missing}");
        // Without --vehicle-certs the base is used as it is.
        let plain = vehicle_config(&base, None, "v0002").unwrap();
        assert_eq!(format!("{plain}"), format!("{base}"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
