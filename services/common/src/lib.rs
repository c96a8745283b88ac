//! # roadprof-service — the glue every roadprof service process shares
//!
//! - [`config`]: the boot configuration (`deploy/roadprof.toml`) and the command-line options
//!   every binary accepts ([`CommonArgs`]).
//! - [`ipc`]: the iceoryx2 node, publishers/subscribers paired with wake-up events, heartbeats,
//!   live-settings request-response; QoS from `roadprof-proto`.
//! - [`stage`]: the WaitSet event loop of a processing service.
//! - [`adapter`]: the per-corner service both processing services are (seq pairing, end of
//!   drive, live-settings rebuild, entry and exit).
//! - [`error`]: [`ServiceError`], a failure with its transient/permanent class and exit status.
//! - [`live`]: live settings: one request, one validated, atomic change.
//! - [`settings_tree`]: the one walker/merger/validator of the method-settings tree (live
//!   settings, the gateway's JSON, the command line's `--set`).
//! - [`seq`]: lost-message counting from `seq` gaps.
//! - [`csv_io`]: the drive-CSV reader and the estimate-CSV writer (also used by the `roadprof`
//!   command, so `tap states` writes the bytes `roadprof replay` writes).
//! - [`decimal`]: the drive reader's number parser (the standard parser's values, faster).
//! - [`wire`]: conversions between the wire messages of `roadprof-proto` and the estimator
//!   core's types.
//! - [`clock`]: the host-wide monotonic clock of `t_ns`.

pub mod adapter;
pub mod clock;
pub mod config;
pub mod csv_io;
pub mod decimal;
pub mod design_cache;
pub mod error;
pub mod ipc;
pub mod live;
pub mod log;
pub mod realtime;
pub mod seq;
pub mod settings_tree;
pub mod stage;
pub mod wire;

use std::path::PathBuf;
use std::time::Duration;

use roadprof_estimator::vehicle::SensorNoise;

pub use config::{BootConfig, ConfigError};
pub use error::ServiceError;
pub use ipc::{Flow, Ipc, IpcError};

/// Options every roadprof service binary accepts (they override the config file).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct CommonArgs {
    /// Boot configuration file (default: built-in defaults, see deploy/roadprof.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Vehicle id (part of every service name).
    #[arg(long)]
    pub vehicle_id: Option<String>,
    /// iceoryx2 file prefix (isolates independent pipelines or tests).
    #[arg(long)]
    pub iox_prefix: Option<String>,
    /// iceoryx2 root directory.
    #[arg(long)]
    pub iox_root: Option<String>,
    /// Vehicle preset or vehicle TOML.
    #[arg(long)]
    pub vehicle: Option<String>,
    /// Number of corners (1-4).
    #[arg(long)]
    pub corners: Option<usize>,
    /// Sample rate, Hz (0 = the vehicle's).
    #[arg(long)]
    pub sample_rate: Option<f64>,
    /// Lossless flow (publishers wait for slow subscribers); for pushing recorded drives.
    #[arg(long)]
    pub lossless: bool,
    /// SCHED_FIFO priority of the sample-path services, 1-99 (0 = normal scheduling).
    #[arg(long)]
    pub rt_priority: Option<u8>,
    /// CPU cores the sample-path services run on, e.g. `1` or `0,1`.
    #[arg(long, value_delimiter = ',')]
    pub cpus: Option<Vec<usize>>,
    /// Lock the sample-path services' memory against paging.
    #[arg(long)]
    pub lock_memory: bool,
    /// The observer and classifier spin on their input instead of sleeping (a core each).
    #[arg(long)]
    pub busy_poll: bool,
    /// Folder of the observer's design cache ("off" = none; default: the user's cache folder).
    #[arg(long)]
    pub design_cache: Option<String>,
}

impl CommonArgs {
    /// Loads the config file and applies the overrides; validates the result.
    pub fn load(&self) -> Result<BootConfig, ConfigError> {
        let mut c = BootConfig::load(self.config.as_deref())?;
        self.apply(&mut c);
        c.validate()?;
        Ok(c)
    }

    /// Applies the overrides to `c`.
    pub fn apply(&self, c: &mut BootConfig) {
        if let Some(v) = &self.vehicle_id {
            c.pipeline.vehicle_id = v.clone();
        }
        if let Some(v) = &self.iox_prefix {
            c.iceoryx2.prefix = v.clone();
        }
        if let Some(v) = &self.iox_root {
            c.iceoryx2.root_path = v.clone();
        }
        if let Some(v) = &self.vehicle {
            c.pipeline.vehicle = v.clone();
        }
        if let Some(v) = self.corners {
            c.pipeline.corners = v;
        }
        if let Some(v) = self.sample_rate {
            c.pipeline.sample_rate_hz = v;
        }
        if self.lossless {
            c.pipeline.lossless = true;
        }
        if let Some(v) = self.rt_priority {
            c.realtime.priority = v;
        }
        if let Some(v) = &self.cpus {
            c.realtime.cpus = v.clone();
        }
        if self.lock_memory {
            c.realtime.lock_memory = true;
        }
        if self.busy_poll {
            c.realtime.busy_poll = true;
        }
        if let Some(v) = &self.design_cache {
            c.pipeline.design_cache = v.clone();
        }
    }

    /// These options as command-line arguments (for `roadprof up` to pass to its children).
    pub fn to_args(&self) -> Vec<String> {
        let mut a = Vec::new();
        let mut push = |k: &str, v: String| {
            a.push(k.to_string());
            a.push(v);
        };
        if let Some(v) = &self.config {
            push("--config", v.to_string_lossy().into_owned());
        }
        if let Some(v) = &self.vehicle_id {
            push("--vehicle-id", v.clone());
        }
        if let Some(v) = &self.iox_prefix {
            push("--iox-prefix", v.clone());
        }
        if let Some(v) = &self.iox_root {
            push("--iox-root", v.clone());
        }
        if let Some(v) = &self.vehicle {
            push("--vehicle", v.clone());
        }
        if let Some(v) = self.corners {
            push("--corners", v.to_string());
        }
        if let Some(v) = self.sample_rate {
            push("--sample-rate", v.to_string());
        }
        if self.lossless {
            a.push("--lossless".into());
        }
        if let Some(v) = self.rt_priority {
            a.push("--rt-priority".into());
            a.push(v.to_string());
        }
        if let Some(v) = &self.cpus {
            let list: Vec<String> = v.iter().map(|c| c.to_string()).collect();
            a.push("--cpus".into());
            a.push(list.join(","));
        }
        if self.lock_memory {
            a.push("--lock-memory".into());
        }
        if self.busy_poll {
            a.push("--busy-poll".into());
        }
        if let Some(v) = &self.design_cache {
            a.push("--design-cache".into());
            a.push(v.clone());
        }
        a
    }
}

/// The output flow the pipeline config asks for.
pub fn flow_of(c: &BootConfig) -> Flow {
    if c.pipeline.lossless {
        Flow::Lossless(Duration::from_millis(c.pipeline.lossless_timeout_ms))
    } else {
        Flow::Realtime
    }
}

/// Parses a noise spec: `none`, `realistic` or `POS,ACC,FORCE` standard deviations.
pub fn parse_noise(text: &str) -> Result<SensorNoise, String> {
    let noise = match text {
        "none" => SensorNoise::NONE,
        "realistic" => SensorNoise::REALISTIC,
        other => {
            let parts: Vec<f64> = other
                .split(',')
                .map(|p| p.trim().parse::<f64>())
                .collect::<Result<_, _>>()
                .map_err(|_| format!("'{other}': expected none, realistic or POS,ACC,FORCE"))?;
            let [pos_m, acc_mps2, force_n] = parts[..] else {
                return Err(format!("'{other}': expected three values POS,ACC,FORCE"));
            };
            SensorNoise {
                pos_m,
                acc_mps2,
                force_n,
            }
        }
    };
    noise.validate().map_err(|e| e.to_string())?;
    Ok(noise)
}

/// How a service's run ended without an error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ended {
    /// SIGINT/SIGTERM (or a stop request).
    Stopped,
    /// A finite drive is over.
    DriveDone,
}

/// The common shape of a service binary's `cli_main`: parse `argv` (program name first) as
/// `program` (with `about` for `--help` if given), set up, run; returns the exit status.
/// 0 = clean end (or `--help`); 2 = bad arguments or a permanent error (configuration, method,
/// source), which `roadprof up` and systemd do not restart; 1 = a transient failure.
pub fn service_main<A: clap::Parser, T>(
    program: &'static str,
    about: Option<&'static str>,
    argv: impl IntoIterator<Item = String>,
    setup: impl FnOnce(&A) -> Result<T, ServiceError>,
    run: impl FnOnce(T) -> Result<Ended, ServiceError>,
) -> i32 {
    log::init(program);
    let mut command = <A as clap::CommandFactory>::command()
        .name(program)
        .bin_name(program);
    if let Some(about) = about {
        command = command.about(about);
    }
    let args = match command
        .try_get_matches_from(argv)
        .and_then(|m| <A as clap::FromArgMatches>::from_arg_matches(&m))
    {
        Ok(a) => a,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() { 2 } else { 0 };
        }
    };
    let outcome = setup(&args).and_then(run);
    match outcome {
        Ok(Ended::Stopped) => {
            log::info("stopped");
            0
        }
        Ok(Ended::DriveDone) => {
            log::info("drive done");
            0
        }
        Err(e) => {
            log::error(&e.to_string());
            e.exit_status()
        }
    }
}
