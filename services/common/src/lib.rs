//! # roadprof-service — the glue every roadprof service process shares
//!
//! - [`config`]: the boot configuration (`deploy/roadprof.toml`) and the command-line options
//!   every binary accepts ([`CommonArgs`]).
//! - [`ipc`]: the iceoryx2 node, publishers/subscribers paired with wake-up events, heartbeats,
//!   live-settings request-response; QoS from `roadprof-proto`.
//! - [`stage`]: the WaitSet event loop of a processing service.
//! - [`live`]: validated path-addressed live settings.
//! - [`seq`]: lost-message counting from `seq` gaps.
//! - [`csv_io`]: the drive-CSV reader and the estimate-CSV writer (also used by the `roadprof`
//!   command, so `tap states` writes the bytes `roadprof replay` writes).
//! - [`clock`]: the host-wide monotonic clock of `t_ns`.

pub mod clock;
pub mod config;
pub mod csv_io;
pub mod ipc;
pub mod live;
pub mod log;
pub mod seq;
pub mod stage;

use std::path::PathBuf;
use std::time::Duration;

use roadprof_estimator::vehicle::SensorNoise;

pub use config::{BootConfig, ConfigError};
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

/// The common shape of a service binary's `cli_main`: parse `argv` (program name first), set
/// up, run; returns the exit status. 0 = clean end (or `--help`), 2 = bad arguments or
/// configuration (a permanent error `roadprof up` does not restart), 1 = failure while running.
pub fn service_main<A: clap::Parser, T>(
    program: &str,
    argv: impl IntoIterator<Item = String>,
    setup: impl FnOnce(&A) -> Result<T, String>,
    run: impl FnOnce(T) -> Result<(), String>,
) -> i32 {
    log::init(program);
    let args = match A::try_parse_from(argv) {
        Ok(a) => a,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() { 2 } else { 0 };
        }
    };
    let ready = match setup(&args) {
        Ok(x) => x,
        Err(e) => {
            log::error(&e);
            return 2;
        }
    };
    match run(ready) {
        Ok(()) => 0,
        Err(e) => {
            log::error(&e);
            1
        }
    }
}
