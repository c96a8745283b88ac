//! Boot configuration: one TOML file (`deploy/roadprof.toml`) read by every service and by
//! `roadprof up`, parsed strictly (`deny_unknown_fields`), with command-line overrides.
//!
//! Boot config (names, rates, sources, supervision) is loaded once at start; the estimator's
//! method settings (`methods` file) are the initial values of the live settings, which can then
//! be changed over iceoryx2 (see [`crate::live`]).

use std::path::{Path, PathBuf};
use std::str::FromStr;

use roadprof_estimator::methods::{ClassifierMethod, MethodSettings, ObserverMethod};
use roadprof_estimator::vehicle::VehicleConfig;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// What can be wrong with the boot configuration.
#[derive(Debug, Error)]
pub enum ConfigError {
    /// A file cannot be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// File.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// A file does not parse or has unknown keys.
    #[error("{path}: {message}")]
    Parse {
        /// File.
        path: PathBuf,
        /// What the parser said (line, key).
        message: String,
    },
    /// A value is out of range or inconsistent.
    #[error("{key}: {message}")]
    Invalid {
        /// The key (`section.name`).
        key: String,
        /// What is expected.
        message: String,
    },
}

/// The whole boot configuration (`deploy/roadprof.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct BootConfig {
    /// The vehicle and the estimation methods, shared by every service.
    pub pipeline: PipelineConfig,
    /// iceoryx2 set-up.
    pub iceoryx2: IpcConfig,
    /// The acquisition service's source.
    pub acquisition: AcquisitionConfig,
    /// `roadprof up`'s supervision.
    pub supervisor: SupervisorConfig,
    /// Real-time options of the sample-path services.
    pub realtime: crate::realtime::RealtimeConfig,
    /// `[gateway]`: kept as a table here and parsed strictly by `roadprof-gateway` itself
    /// (`roadprof_gateway::GatewayConfig`), so the other services need not know its keys.
    pub gateway: toml::Table,
    /// The vehicle service (whole-car preview, segments, fused state).
    pub vehicle: VehicleServiceConfig,
}

/// `[vehicle]`: the vehicle service.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VehicleServiceConfig {
    /// Length of the road segments summarised per corner, m; 0 = off.
    pub segment_m: f64,
    /// Which per-sample classes the segments summarise.
    pub segment_classes: SegmentClasses,
}

impl Default for VehicleServiceConfig {
    fn default() -> Self {
        VehicleServiceConfig {
            segment_m: 100.0,
            segment_classes: SegmentClasses::default(),
        }
    }
}

/// `[vehicle] segment_classes`: the per-sample classes a corner's road segments summarise.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SegmentClasses {
    /// The vehicle service's own spatial classifier per corner on the road estimates, deciding
    /// each sample from its stretch's level averaged about it, up to half a minute later (the
    /// classifier's settings with `SpatialClassifierSettings::smoothed`, as `roadprof segments
    /// --smooth`): a map can wait, and it is right more often. The live classes from the
    /// classifier service when that is not the spatial classifier.
    #[default]
    Smoothed,
    /// The classifier service's live classes (decided within 0.5 s).
    Live,
}

impl std::str::FromStr for SegmentClasses {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "smoothed" => Ok(SegmentClasses::Smoothed),
            "live" => Ok(SegmentClasses::Live),
            other => Err(format!("{other}: expected `smoothed` or `live`")),
        }
    }
}

/// `[pipeline]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PipelineConfig {
    /// Vehicle id: part of every service name (`roadprof/<id>/…`); 1–32 of `A-Za-z0-9_-`.
    pub vehicle_id: String,
    /// Vehicle preset name or vehicle TOML path (relative to this file).
    pub vehicle: String,
    /// Corners handled, 1–4 (FL, FR, RL, RR in that order).
    pub corners: usize,
    /// Sample rate, Hz; 0 = the vehicle file's. The simulator produces at this rate and the
    /// estimators are built for it (a CSV source must have been recorded at it).
    pub sample_rate_hz: f64,
    /// Observer name; "" = the best measured (the core's default).
    pub observer: String,
    /// Classifier name; "" = the core's default.
    pub classifier: String,
    /// Method-settings TOML (sections `[observer.*]`, `[classifier.*]`); "" = defaults.
    pub methods: String,
    /// Lossless flow: publishers wait (up to `lossless_timeout_ms`) for slow subscribers
    /// instead of dropping. For pushing a recorded drive through as fast as possible; live
    /// operation keeps it off so that no subscriber can slow a publisher.
    pub lossless: bool,
    /// How long a lossless publisher waits for one subscriber before dropping for it, ms.
    pub lossless_timeout_ms: u64,
    /// Folder where the observer keeps its designs (the Kalman observer's Riccati solutions,
    /// keyed by a hash of everything they depend on) between starts: "" = the user's cache
    /// (`$XDG_CACHE_HOME/roadprof/designs`, else `~/.cache/roadprof/designs`), "off" = none,
    /// else a folder (relative to this file).
    pub design_cache: String,
}

impl Default for PipelineConfig {
    fn default() -> Self {
        PipelineConfig {
            vehicle_id: "car".into(),
            vehicle: "sedan".into(),
            corners: 4,
            sample_rate_hz: 0.0,
            observer: String::new(),
            classifier: String::new(),
            methods: String::new(),
            lossless: false,
            lossless_timeout_ms: 2000,
            design_cache: String::new(),
        }
    }
}

/// `[iceoryx2]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IpcConfig {
    /// Prefix of every iceoryx2 file (shared memory in /dev/shm, node and service files);
    /// "" = iceoryx2's default `iox2_`. Other software subscribing needs the same prefix.
    pub prefix: String,
    /// iceoryx2 root directory; "" = iceoryx2's default (`/tmp/iceoryx2/`).
    pub root_path: String,
    /// An iceoryx2 config file; "" = built-in defaults (no file lookup, no warning).
    pub config_file: String,
    /// iceoryx2's own log level: trace, debug, info, warn, error, fatal.
    pub log_level: String,
}

impl Default for IpcConfig {
    fn default() -> Self {
        IpcConfig {
            prefix: String::new(),
            root_path: String::new(),
            config_file: String::new(),
            log_level: "warn".into(),
        }
    }
}

/// `[acquisition]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AcquisitionConfig {
    /// `sim` (the built-in simulator) or `csv:PATH` (a drive CSV, relative to this file).
    pub source: String,
    /// Pacing: `realtime` (the drive's own time), `max` (as fast as the pipeline goes,
    /// lossless) or a number N (N samples per second per corner).
    pub rate: String,
    /// Simulator drive length, s; 0 = endless.
    pub duration_s: f64,
    /// The simulated drive is a chain of segments this long, s (each a fresh road with its own
    /// ISO pieces and speed changes, built while driving; short segments keep memory small).
    pub segment_s: f64,
    /// ISO classes the simulated roads are drawn from (letters A-H).
    pub classes: Vec<String>,
    /// Simulated speed range, km/h.
    pub speed_kmh: [f64; 2],
    /// Simulator seed (roads, speeds, noise).
    pub seed: u64,
    /// Simulator sensor noise: `none`, `realistic`, or `POS,ACC,FORCE` standard deviations.
    pub noise: String,
    /// Wheelbase, m: the rear corners see the front road this far behind.
    pub wheelbase_m: f64,
    /// Simulated position fixes per second (0 = no positions): the simulated car drives
    /// `route` along its odometer and publishes a fix this often on `roadprof/<v>/positions`.
    pub gnss_hz: f64,
    /// The simulated car's route, `[lat_deg, lon_deg]` points (at least two; past the last the
    /// route is driven again from the first). Empty = the built-in 5.5 km loop.
    pub route: Vec<[f64; 2]>,
    /// Before the first sample, wait this long for the observer to subscribe, s.
    pub wait_for_subscriber_s: f64,
    /// After the end of a finite drive, wait this long for the observer to pass the
    /// end-of-drive marker on before exiting (so nothing buffered is dropped), s.
    pub drain_timeout_s: f64,
}

impl Default for AcquisitionConfig {
    fn default() -> Self {
        AcquisitionConfig {
            source: "sim".into(),
            rate: "realtime".into(),
            duration_s: 0.0,
            segment_s: 60.0,
            classes: ["A", "B", "C", "D", "E"].map(String::from).to_vec(),
            speed_kmh: [20.0, 100.0],
            seed: 1,
            noise: "realistic".into(),
            wheelbase_m: 2.7,
            gnss_hz: 10.0,
            route: Vec::new(),
            wait_for_subscriber_s: 10.0,
            drain_timeout_s: 30.0,
        }
    }
}

/// The services `[supervisor] services` may name.
pub const SERVICES: [&str; 5] = [
    "acquisition",
    "observer",
    "classifier",
    "gateway",
    "vehicle",
];

/// `[supervisor]` (`roadprof up`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SupervisorConfig {
    /// Services started, in start order (downstream first so nothing is published unheard).
    pub services: Vec<String>,
    /// Directory of the service binaries; "" = beside the `roadprof` executable.
    pub bin_dir: String,
    /// First restart delay after a crash, ms (doubles per crash in a row).
    pub restart_initial_ms: u64,
    /// Largest restart delay, ms.
    pub restart_max_ms: u64,
    /// A service running this long is stable again: the next crash restarts after the first delay, s.
    pub stable_after_s: f64,
    /// How long to wait for a started service's first heartbeat, s.
    pub start_timeout_s: f64,
    /// How long a stopping service gets between SIGTERM and SIGKILL, ms.
    pub stop_timeout_ms: u64,
    /// Status line refresh period, ms.
    pub status_period_ms: u64,
}

impl Default for SupervisorConfig {
    fn default() -> Self {
        SupervisorConfig {
            services: vec![
                "gateway".into(),
                "vehicle".into(),
                "classifier".into(),
                "observer".into(),
                "acquisition".into(),
            ],
            bin_dir: String::new(),
            restart_initial_ms: 100,
            restart_max_ms: 5000,
            stable_after_s: 10.0,
            start_timeout_s: 10.0,
            stop_timeout_ms: 3000,
            status_period_ms: 250,
        }
    }
}

/// Where acquisition takes its samples from.
#[derive(Debug, Clone, PartialEq)]
pub enum Source {
    /// The built-in simulator.
    Sim,
    /// A drive CSV.
    Csv(PathBuf),
}

impl FromStr for Source {
    type Err = ConfigError;
    fn from_str(s: &str) -> Result<Source, ConfigError> {
        if s == "sim" {
            return Ok(Source::Sim);
        }
        match s.strip_prefix("csv:") {
            Some(p) if !p.is_empty() => Ok(Source::Csv(PathBuf::from(p))),
            _ => Err(ConfigError::Invalid {
                key: "acquisition.source".into(),
                message: format!("'{s}': expected sim or csv:FILE"),
            }),
        }
    }
}

/// How fast acquisition publishes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Rate {
    /// At the drive's own time (sample rate).
    Realtime,
    /// As fast as the pipeline takes them (lossless).
    Max,
    /// This many samples per second per corner.
    Hz(f64),
}

impl FromStr for Rate {
    type Err = ConfigError;
    fn from_str(s: &str) -> Result<Rate, ConfigError> {
        match s {
            "realtime" => Ok(Rate::Realtime),
            "max" => Ok(Rate::Max),
            n => match n.parse::<f64>() {
                Ok(hz) if hz.is_finite() && (0.01..=1e6).contains(&hz) => Ok(Rate::Hz(hz)),
                _ => Err(ConfigError::Invalid {
                    key: "acquisition.rate".into(),
                    message: format!(
                        "'{s}': expected realtime, max or samples per second (0.01 .. 1e6)"
                    ),
                }),
            },
        }
    }
}

impl BootConfig {
    /// Reads `path` (or the built-in defaults when `None`); relative paths inside are
    /// resolved against the file's directory.
    pub fn load(path: Option<&Path>) -> Result<BootConfig, ConfigError> {
        let Some(path) = path else {
            let c = BootConfig::default();
            c.validate()?;
            return Ok(c);
        };
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut c = BootConfig::parse(&text, path)?;
        let base = path.parent().unwrap_or(Path::new(""));
        c.resolve_paths(base);
        c.validate()?;
        Ok(c)
    }

    /// Parses TOML text (`path` names it in messages); no validation.
    pub fn parse(text: &str, path: &Path) -> Result<BootConfig, ConfigError> {
        toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })
    }

    fn resolve_paths(&mut self, base: &Path) {
        let resolve = |p: &str| -> String {
            if p.is_empty() || Path::new(p).is_absolute() {
                p.to_string()
            } else {
                base.join(p).to_string_lossy().into_owned()
            }
        };
        let v = &self.pipeline.vehicle;
        if v.ends_with(".toml") || v.contains('/') {
            self.pipeline.vehicle = resolve(v);
        }
        self.pipeline.methods = resolve(&self.pipeline.methods);
        if self.pipeline.design_cache != "off" {
            self.pipeline.design_cache = resolve(&self.pipeline.design_cache);
        }
        self.iceoryx2.config_file = resolve(&self.iceoryx2.config_file);
        if let Some(p) = self.acquisition.source.strip_prefix("csv:") {
            self.acquisition.source = format!("csv:{}", resolve(p));
        }
        if !self.supervisor.bin_dir.is_empty() {
            self.supervisor.bin_dir = resolve(&self.supervisor.bin_dir);
        }
    }

    /// Checks every value that can be checked without opening files; names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |key: &str, message: String| {
            Err(ConfigError::Invalid {
                key: key.into(),
                message,
            })
        };
        self.realtime.validate()?;
        let p = &self.pipeline;
        if let Err(e) = roadprof_proto::check_vehicle_id(&p.vehicle_id) {
            return bad("pipeline.vehicle_id", e.to_string());
        }
        if !(1..=roadprof_proto::MAX_CORNERS).contains(&p.corners) {
            return bad("pipeline.corners", format!("{}: expected 1..=4", p.corners));
        }
        if !(p.sample_rate_hz == 0.0 || (1.0..=1000.0).contains(&p.sample_rate_hz)) {
            return bad(
                "pipeline.sample_rate_hz",
                format!(
                    "{}: expected 0 (vehicle's) or 1 .. 1000 Hz",
                    p.sample_rate_hz
                ),
            );
        }
        self.observer_method()?;
        self.classifier_method()?;
        if !(1..=600_000).contains(&p.lossless_timeout_ms) {
            return bad(
                "pipeline.lossless_timeout_ms",
                "expected 1 .. 600000 ms".into(),
            );
        }
        let prefix = &self.iceoryx2.prefix;
        if prefix.len() > 32
            || !prefix
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-' || b == b'.')
        {
            return bad(
                "iceoryx2.prefix",
                format!("'{prefix}': up to 32 of A-Za-z0-9_-."),
            );
        }
        if crate::ipc::parse_log_level(&self.iceoryx2.log_level).is_none() {
            return bad(
                "iceoryx2.log_level",
                format!(
                    "'{}': expected trace, debug, info, warn, error or fatal",
                    self.iceoryx2.log_level
                ),
            );
        }
        let a = &self.acquisition;
        self.source()?;
        self.rate()?;
        if !(a.duration_s.is_finite() && a.duration_s >= 0.0 && a.duration_s <= 1e7) {
            return bad(
                "acquisition.duration_s",
                "expected 0 (endless) .. 1e7 s".into(),
            );
        }
        if !(a.segment_s.is_finite() && (5.0..=600.0).contains(&a.segment_s)) {
            return bad("acquisition.segment_s", "expected 5 .. 600 s".into());
        }
        if a.classes.is_empty()
            || a.classes
                .iter()
                .any(|c| roadprof_estimator::IsoClass::from_letter(c).is_none())
        {
            return bad(
                "acquisition.classes",
                format!("{:?}: expected one or more of A-H", a.classes),
            );
        }
        let [lo, hi] = a.speed_kmh;
        if !(lo.is_finite() && hi.is_finite() && 1.0 <= lo && lo <= hi && hi <= 250.0) {
            return bad(
                "acquisition.speed_kmh",
                "expected [low, high] with 1 <= low <= high <= 250 km/h".into(),
            );
        }
        if let Err(e) = crate::parse_noise(&a.noise) {
            return bad("acquisition.noise", e);
        }
        if !(a.wheelbase_m.is_finite() && (0.1..=20.0).contains(&a.wheelbase_m)) {
            return bad("acquisition.wheelbase_m", "expected 0.1 .. 20 m".into());
        }
        if !(a.gnss_hz.is_finite() && (0.0..=1000.0).contains(&a.gnss_hz)) {
            return bad(
                "acquisition.gnss_hz",
                "expected 0 .. 1000 fixes per second".into(),
            );
        }
        if let Err(e) = self.route() {
            return bad("acquisition.route", e.to_string());
        }
        if !(a.wait_for_subscriber_s.is_finite()
            && (0.0..=3600.0).contains(&a.wait_for_subscriber_s))
        {
            return bad(
                "acquisition.wait_for_subscriber_s",
                "expected 0 .. 3600 s".into(),
            );
        }
        if !(a.drain_timeout_s.is_finite() && (0.0..=3600.0).contains(&a.drain_timeout_s)) {
            return bad("acquisition.drain_timeout_s", "expected 0 .. 3600 s".into());
        }
        let seg = self.vehicle.segment_m;
        if !(seg == 0.0 || (seg.is_finite() && (10.0..=1e6).contains(&seg))) {
            return bad(
                "vehicle.segment_m",
                format!("{seg}: expected 0 (off) or 10 ..= 1e6 m"),
            );
        }
        let s = &self.supervisor;
        for name in &s.services {
            if !SERVICES.contains(&name.as_str()) {
                return bad(
                    "supervisor.services",
                    format!("unknown service '{name}'; valid: {}", SERVICES.join(", ")),
                );
            }
        }
        if s.restart_initial_ms == 0 || s.restart_initial_ms > s.restart_max_ms {
            return bad(
                "supervisor.restart_initial_ms",
                "expected 1 .. restart_max_ms".into(),
            );
        }
        if s.restart_max_ms > 600_000 {
            return bad("supervisor.restart_max_ms", "expected <= 600000 ms".into());
        }
        for (key, v) in [
            ("supervisor.stable_after_s", s.stable_after_s),
            ("supervisor.start_timeout_s", s.start_timeout_s),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 3600.0) {
                return bad(key, "expected 0 < value <= 3600 s".into());
            }
        }
        if !(1..=60_000).contains(&s.stop_timeout_ms) {
            return bad(
                "supervisor.stop_timeout_ms",
                "expected 1 .. 60000 ms".into(),
            );
        }
        if !(10..=60_000).contains(&s.status_period_ms) {
            return bad(
                "supervisor.status_period_ms",
                "expected 10 .. 60000 ms".into(),
            );
        }
        Ok(())
    }

    /// The observer (the core's default when `pipeline.observer` is empty).
    pub fn observer_method(&self) -> Result<ObserverMethod, ConfigError> {
        let name = &self.pipeline.observer;
        if name.is_empty() {
            return Ok(ObserverMethod::default());
        }
        name.parse().map_err(
            |e: roadprof_estimator::EstimatorError| ConfigError::Invalid {
                key: "pipeline.observer".into(),
                message: e.to_string(),
            },
        )
    }

    /// The classifier (the core's default when `pipeline.classifier` is empty).
    pub fn classifier_method(&self) -> Result<ClassifierMethod, ConfigError> {
        let name = &self.pipeline.classifier;
        if name.is_empty() {
            return Ok(ClassifierMethod::default());
        }
        name.parse().map_err(
            |e: roadprof_estimator::EstimatorError| ConfigError::Invalid {
                key: "pipeline.classifier".into(),
                message: e.to_string(),
            },
        )
    }

    /// The simulated car's route (`[acquisition] route`, or the built-in loop when empty).
    pub fn route(
        &self,
    ) -> Result<roadprof_estimator::sim::Route, roadprof_estimator::EstimatorError> {
        let points: Vec<(f64, f64)> = if self.acquisition.route.is_empty() {
            roadprof_estimator::sim::DEFAULT_ROUTE.to_vec()
        } else {
            self.acquisition
                .route
                .iter()
                .map(|p| (p[0], p[1]))
                .collect()
        };
        roadprof_estimator::sim::Route::new(&points)
    }

    /// The parsed source.
    pub fn source(&self) -> Result<Source, ConfigError> {
        self.acquisition.source.parse()
    }

    /// The parsed rate.
    pub fn rate(&self) -> Result<Rate, ConfigError> {
        self.acquisition.rate.parse()
    }

    /// The observer's design cache `[pipeline] design_cache` names (None when "off", or when
    /// the default is asked for and there is no home folder).
    pub fn design_store(&self) -> Option<crate::design_cache::FileSolutionStore> {
        match self.pipeline.design_cache.as_str() {
            "off" => None,
            "" => {
                crate::design_cache::default_dir().map(crate::design_cache::FileSolutionStore::new)
            }
            dir => Some(crate::design_cache::FileSolutionStore::new(dir)),
        }
    }

    /// The vehicle, with `sample_rate_hz` applied.
    pub fn vehicle(&self) -> Result<VehicleConfig, ConfigError> {
        let mut v = load_vehicle(&self.pipeline.vehicle)?;
        if self.pipeline.sample_rate_hz > 0.0 {
            v = v.at_rate(self.pipeline.sample_rate_hz);
        }
        v.validate().map_err(|e| ConfigError::Invalid {
            key: "pipeline.vehicle".into(),
            message: e.to_string(),
        })?;
        Ok(v)
    }

    /// The initial method settings.
    pub fn method_settings(&self) -> Result<MethodSettings, ConfigError> {
        let path = &self.pipeline.methods;
        if path.is_empty() {
            return Ok(MethodSettings::default());
        }
        let p = Path::new(path);
        let text = std::fs::read_to_string(p).map_err(|source| ConfigError::Io {
            path: p.to_path_buf(),
            source,
        })?;
        let s: MethodSettings = toml::from_str(&text).map_err(|e| ConfigError::Parse {
            path: p.to_path_buf(),
            message: e.to_string(),
        })?;
        s.validate().map_err(|e| ConfigError::Invalid {
            key: path.to_string(),
            message: e.to_string(),
        })?;
        Ok(s)
    }
}

/// Resolves a vehicle preset name or a vehicle TOML path (the same rule as the `roadprof`
/// command's `--vehicle`, so services and offline replay build the same vehicle).
pub fn load_vehicle(spec: &str) -> Result<VehicleConfig, ConfigError> {
    let path = Path::new(spec);
    let looks_like_file = path.exists() || spec.ends_with(".toml") || spec.contains('/');
    if !looks_like_file {
        return VehicleConfig::preset(spec).map_err(|e| ConfigError::Invalid {
            key: "pipeline.vehicle".into(),
            message: format!("{e} (or give a vehicle TOML file)"),
        });
    }
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let vehicle: VehicleConfig = toml::from_str(&text).map_err(|e| ConfigError::Parse {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    vehicle.validate().map_err(|e| ConfigError::Invalid {
        key: spec.to_string(),
        message: e.to_string(),
    })?;
    Ok(vehicle)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_strict_parsing_names_bad_keys() {
        BootConfig::default().validate().unwrap();
        let err = BootConfig::parse("[pipeline]\nvehicel = \"suv\"\n", Path::new("x.toml"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("vehicel"), "{err}");
        let mut c = BootConfig::default();
        c.pipeline.corners = 5;
        assert!(c.validate().unwrap_err().to_string().contains("corners"));
        let mut c = BootConfig::default();
        c.acquisition.rate = "fast".into();
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("acquisition.rate")
        );
        let mut c = BootConfig::default();
        c.pipeline.vehicle_id = "a/b".into();
        assert!(c.validate().unwrap_err().to_string().contains("vehicle_id"));
        let mut c = BootConfig::default();
        c.vehicle.segment_m = 5.0;
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("vehicle.segment_m")
        );
        let mut c = BootConfig::default();
        c.supervisor.services.push("radar".into());
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("radar") && e.contains("vehicle"), "{e}");
    }

    #[test]
    fn the_deployed_file_documents_every_key_with_its_default() {
        let text = include_str!("../../../deploy/roadprof.toml");
        let c = BootConfig::parse(text, Path::new("deploy/roadprof.toml")).unwrap();
        c.validate().unwrap();
        // `[gateway]` is the gateway's own: roadprof-gateway's tests check its keys.
        let c = BootConfig {
            gateway: toml::Table::new(),
            ..c
        };
        assert_eq!(c, BootConfig::default());
        // Every key of every section appears, preceded by a comment.
        let tree = toml::Value::try_from(BootConfig::default()).unwrap();
        for (section, table) in tree.as_table().unwrap() {
            assert!(
                text.contains(&format!("[{section}]")),
                "[{section}] missing"
            );
            for key in table.as_table().unwrap().keys() {
                let at = text
                    .lines()
                    .position(|l| l.starts_with(&format!("{key} =")))
                    .unwrap_or_else(|| panic!("{section}.{key} is not in the file"));
                let prev = text.lines().nth(at - 1).unwrap();
                assert!(prev.starts_with('#'), "{section}.{key} is not documented");
            }
        }
    }

    #[test]
    fn sources_and_rates_parse() {
        assert_eq!("sim".parse::<Source>().unwrap(), Source::Sim);
        assert_eq!(
            "csv:/x/d.csv".parse::<Source>().unwrap(),
            Source::Csv("/x/d.csv".into())
        );
        assert!("csv:".parse::<Source>().is_err());
        assert_eq!("max".parse::<Rate>().unwrap(), Rate::Max);
        assert_eq!("1000".parse::<Rate>().unwrap(), Rate::Hz(1000.0));
        assert!("-3".parse::<Rate>().is_err());
    }

    #[test]
    fn relative_paths_follow_the_file() {
        let dir = std::env::temp_dir().join(format!("rp-cfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("c.toml");
        std::fs::write(
            &file,
            "[acquisition]\nsource = \"csv:drive.csv\"\n[pipeline]\nvehicle = \"sedan\"\n\
             design_cache = \"designs\"\n",
        )
        .unwrap();
        let mut c = BootConfig::load(Some(&file)).unwrap();
        assert_eq!(
            c.source().unwrap(),
            Source::Csv(dir.join("drive.csv")),
            "{c:?}"
        );
        assert_eq!(c.pipeline.vehicle, "sedan");
        assert_eq!(c.design_store().unwrap().dir(), dir.join("designs"));
        c.pipeline.design_cache = "off".into();
        assert_eq!(c.design_store(), None);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
