//! The `roadprof` command: simulate drives, identify a car, replay and evaluate the road
//! estimators offline.
//!
//! ```text
//! roadprof simulate --scenario random-iso --vehicle sedan --seed 4 --out drive.csv
//! roadprof identify calib.csv --out vehicle.toml      # from the sensor columns alone
//! roadprof replay drive.csv --vehicle vehicle.toml --out estimates.csv
//! roadprof evaluate drive.csv --vehicle vehicle.toml [--json] [--report DIR] [--compare]
//! roadprof demo            # the quick-start main job
//! roadprof iri profile.csv --segment 100   # International Roughness Index of a profile
//! ```

mod config;
mod csv_io;
mod evaluate;
mod fleet_map;
mod iri;
mod report;
mod segments;
mod svg;
mod tap;
mod up;
mod zenoh_config;

use std::fs::File;
use std::io::{BufWriter, IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, anyhow, bail};
use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use roadprof_estimator::classify::Odometer;
use roadprof_estimator::drive::{Drive, DriveSample};
use roadprof_estimator::identify::{
    ArxSettings, Prefilter, SelfCalibSettings, identify_arx, identify_quarter_car, kalman_road,
    self_calibrate_pooled,
};
use roadprof_estimator::methods::{self, MethodSettings};
use roadprof_estimator::model::OutputSignal;
use roadprof_estimator::observe::{KalmanSettings, SensorAlignment};
use roadprof_estimator::pipeline::Estimate;
use roadprof_estimator::preview::{CornerEvidence, RoadBehind, fused_class};
use roadprof_estimator::sim::{
    DEFAULT_ROUTE, GdChoice, MAX_EVENTS_PER_KM, Route, RouteDriver, SCENARIO_NAMES,
    ScenarioOptions, SimulationOptions, WAVINESS_RANGE, build_scenario_with, simulate,
};
use roadprof_estimator::vehicle::{SensorNoise, VehicleConfig};
use roadprof_proto::{Corner, MAX_CORNERS};

use crate::csv_io::{
    DriveReader, EstimateWriter, RATE_PROBE_ROWS, ReadAhead, ReadStats, WriteBehind, ends_early,
    first_corner_samples, head_rows, read_drive, read_drive_corners, write_drive_on,
};

#[derive(Parser)]
#[command(
    name = "roadprof",
    version,
    about = "Road profile estimation and ISO 8608 classification from suspension sensors"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate a drive of a quarter car over ISO 8608 roads; writes the drive CSV and a JSON sidecar.
    Simulate(SimulateArgs),
    /// Fit the vehicle model (physical parameters with standard errors, sensor noise, ARX for the
    /// paper's observer) from the sensor columns of an ordinary drive; writes a vehicle TOML.
    Identify(IdentifyArgs),
    /// Run an estimator over a drive CSV; writes the estimate CSV (one row per input sample).
    Replay(ReplayArgs),
    /// Replay a drive with truth and print the paper's metrics (table or JSON), optionally plots.
    Evaluate(EvaluateArgs),
    /// The quick-start job: simulate a calibration drive and a noisy random ISO drive, identify the
    /// car, evaluate the default and the paper's method, and draw the report.
    Demo(DemoArgs),
    /// International Roughness Index (Golden Car, TP 46) of a profile CSV `x_m,z_m`, per segment.
    Iri(iri::IriArgs),
    /// Road segments of a drive: per corner and stretch of road its class, Gd(n0), waviness,
    /// IRI, events and position.
    Segments(SegmentsArgs),
    /// Print the effective method settings (defaults, `--config` file and `--set` overrides) as TOML.
    Settings(SettingsArgs),
    /// Run the pipeline (acquisition, observer, classifier) as supervised processes over iceoryx2.
    Up(up::UpArgs),
    /// Subscribe to a running pipeline's samples, estimates or states and write them as CSV.
    Tap(tap::TapArgs),
    /// Run a Zenoh router (the Zenoh library in router mode) until SIGINT/SIGTERM: the hop
    /// between vehicles and the fleet map.
    Router(fleet_map::RouterArgs),
    /// Run a synthetic fleet in real time: N vehicles driving a shared synthetic road network,
    /// each publishing its road segments over its own Zenoh client session as a gateway would
    /// (simulated segment summaries, not the estimator).
    ///
    /// The vehicles drive random walks (a random turn at every junction, 40-60 km/h) over a
    /// road network made from --seed (a jittered grid of 31 bent roads around 45.19 N, 5.72 E,
    /// each with a true ISO 8608 class, Gd(n0) and an IRI computed on its generated profile).
    /// Every 100 m each vehicle publishes one segment message per corner on
    /// `roadprof/<id>/<corner>/segment`, over its own Zenoh client session.
    ///
    /// The segment values are the simulator's segment summaries: the length-weighted truth of
    /// the road driven with an error of the estimator's measured size (Gd(n0) off by 0.11 of a
    /// class per 100 m, nearly all of it shared by every vehicle on the same wheel track, so
    /// about 8–10 % of segments read in a neighbouring class; IRI off by a constant bias per
    /// corner of −2.5 ± 3 % and 1 % per segment; GNSS noise of 2 m), not the output of the
    /// estimator. --truth writes the roads and the truth per map tile as GeoJSON for scoring a
    /// map.
    Fleet(fleet_map::FleetArgs),
    /// Run the fleet roughness map: vehicles' segments in over Zenoh, aggregated per road tile
    /// into a crash-safe store, served as GeoJSON, a page, metrics and a Zenoh queryable.
    Map(fleet_map::MapArgs),
    /// Write the Zenoh configurations of a deployment: a router's (TLS, client certificates,
    /// per-vehicle access control) or a vehicle's, map's or dashboard's.
    ZenohConfig(zenoh_config::ZenohConfigArgs),
    /// Run one service in this process (used by `up` when the service binaries are not installed).
    #[command(hide = true)]
    Service(up::ServiceArgs),
}

#[derive(Args)]
struct SegmentsArgs {
    /// Drive CSV (one corner, or several with a `corner` column; optional `lat_deg,lon_deg`).
    drive: PathBuf,
    /// Vehicle preset or TOML.
    #[arg(long)]
    vehicle: String,
    /// Segment length, m.
    #[arg(long, default_value_t = 100.0)]
    length: f64,
    /// Output CSV (`-` for standard output).
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    methods: MethodArgs,
}

#[derive(Args)]
struct SettingsArgs {
    /// Method settings TOML to start from.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override one setting (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    overrides: Vec<String>,
}

#[derive(Args)]
struct SimulateArgs {
    /// Scenario name (sine, bumps, damping-steps, random-iso, speed-step, chirp, urban, highway, calibration).
    #[arg(long)]
    scenario: String,
    /// Vehicle preset (sedan, suv, compact, inove) or vehicle TOML.
    #[arg(long, default_value = "sedan")]
    vehicle: String,
    /// Random seed (road, scenario choices, noise).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output drive CSV; the sidecar goes beside it with the extension `.json`.
    #[arg(long)]
    out: PathBuf,
    /// Sensor noise: `none`, `realistic` (0.1 mm, 0.02 m/s², 2 N) or `POS,ACC,FORCE` std values.
    #[arg(long, default_value = "realistic")]
    noise: String,
    /// Multiplies the noise levels.
    #[arg(long, default_value_t = 1.0)]
    noise_scale: f64,
    /// Output sample rate, Hz.
    #[arg(long, default_value_t = 200.0)]
    rate: f64,
    /// Internal RK4 rate, Hz (an integer multiple of --rate, ≥ 1000).
    #[arg(long, default_value_t = 1000.0)]
    internal_rate: f64,
    /// Position fixes per second: the car drives `--route` and the CSV gets `lat_deg,lon_deg`
    /// columns (a fix on every 1/HZ s, empty between). 0 = no position columns.
    #[arg(long, default_value_t = 0.0)]
    gnss_hz: f64,
    /// The route with `--gnss-hz`: `LAT,LON;LAT,LON;...` in degrees (at least two points; past
    /// the last it is driven again from the first). Default: the built-in 5.5 km loop.
    #[arg(long)]
    route: Option<String>,
    /// Waviness w of the ISO pieces: `W` for every piece, or `LO,HI` to draw each piece's
    /// uniformly (ISO's simplified spectrum is 2).
    #[arg(long, default_value = "2")]
    waviness: String,
    /// Gd(n0) of the ISO pieces inside their class: `centre` (the class's geometric mean) or
    /// `in-class` (log-uniform inside the class).
    #[arg(long, default_value = "centre")]
    gd: String,
    /// Short events (potholes, speed bumps, expansion joints) per km of road, laid at random.
    #[arg(long, default_value_t = 0.0)]
    events_per_km: f64,
}

/// The road options of `simulate` (`--waviness`, `--gd`, `--events-per-km`), checked against
/// the scenario builder's bounds and named by flag.
fn parse_road_options(a: &SimulateArgs) -> Result<ScenarioOptions> {
    let (w_min, w_max) = WAVINESS_RANGE;
    let number = |t: &str| -> Result<f64> {
        t.trim()
            .parse::<f64>()
            .ok()
            .filter(|w| (w_min..=w_max).contains(w))
            .ok_or_else(|| anyhow!("--waviness: '{t}' is not a waviness in {w_min} .. {w_max}"))
    };
    let waviness_range = match a.waviness.split_once(',') {
        None => {
            let w = number(&a.waviness)?;
            (w, w)
        }
        Some((lo, hi)) => {
            let (lo, hi) = (number(lo)?, number(hi)?);
            if lo > hi {
                bail!("--waviness: the range {lo},{hi} runs backwards (LO,HI)");
            }
            (lo, hi)
        }
    };
    let gd_choice = match a.gd.as_str() {
        "centre" => GdChoice::GeometricMean,
        "in-class" => GdChoice::LogUniform,
        other => bail!("--gd: '{other}' is not one of centre, in-class"),
    };
    if !(0.0..=MAX_EVENTS_PER_KM).contains(&a.events_per_km) {
        bail!(
            "--events-per-km: {} is not a rate in 0 .. {MAX_EVENTS_PER_KM} per km",
            a.events_per_km
        );
    }
    let options = ScenarioOptions {
        gd_choice,
        waviness_range,
        events_per_km: a.events_per_km,
    };
    // The builder's own check, so the two cannot drift apart.
    options.validate().map_err(|e| anyhow!("simulate: {e}"))?;
    Ok(options)
}

/// The route of `--route` (the built-in loop without it).
fn parse_route(text: Option<&str>) -> Result<Route> {
    let points = match text {
        None => DEFAULT_ROUTE.to_vec(),
        Some(t) => t
            .split(';')
            .filter(|p| !p.trim().is_empty())
            .enumerate()
            .map(|(i, p)| {
                let (lat, lon) = p
                    .split_once(',')
                    .ok_or_else(|| anyhow!("--route point {}: '{p}': expected LAT,LON", i + 1))?;
                let num = |v: &str, what: &str| {
                    v.trim().parse::<f64>().map_err(|_| {
                        anyhow!(
                            "--route point {}: {what} '{}' is not a number",
                            i + 1,
                            v.trim()
                        )
                    })
                };
                Ok((num(lat, "latitude")?, num(lon, "longitude")?))
            })
            .collect::<Result<Vec<_>>>()?,
    };
    Route::new(&points).map_err(|e| anyhow!("--route: {e}"))
}

#[derive(Args)]
struct MethodArgs {
    /// Road observer: `kalman` (default, noise-robust) or `paper` (Youla–Kučera, eqs. 3–17).
    #[arg(long, value_parser = str::parse::<methods::ObserverMethod>)]
    observer: Option<methods::ObserverMethod>,
    /// Roughness classifier: `spatial` (default), `welch`, or `paper` (eqs. 20–24).
    #[arg(long, value_parser = str::parse::<methods::ClassifierMethod>)]
    classifier: Option<methods::ClassifierMethod>,
    /// Method settings TOML (sections [observer.paper], [observer.kalman], [classifier.paper], [classifier.spatial]).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override one setting, e.g. `--set observer.paper.lambda=0.999` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    overrides: Vec<String>,
    /// Decide as a replay or a map can and a live car cannot: each sample from its stretch's
    /// level averaged about it, read up to half a minute after it (sets
    /// `classifier.spatial.lookahead_s` and `centred_level`; `--set` still wins).
    #[arg(long)]
    smooth: bool,
}

impl MethodArgs {
    fn resolve(
        &self,
    ) -> Result<(
        methods::ObserverMethod,
        methods::ClassifierMethod,
        MethodSettings,
    )> {
        let smooth = |s: &mut MethodSettings| {
            if self.smooth {
                *s = std::mem::take(s).smoothed();
            }
        };
        let settings =
            config::load_settings_adjusted(self.config.as_deref(), smooth, &self.overrides)?;
        Ok((
            self.observer.unwrap_or_default(),
            self.classifier.unwrap_or_default(),
            settings,
        ))
    }
}

#[derive(Args)]
struct IdentifyArgs {
    /// Calibration drive CSV: about two minutes of ordinary driving. Only the sensor columns are
    /// used; `z_r_true`, when present, only reports the identification's error.
    calib: PathBuf,
    /// Another drive of the same car at the same sample rate, pooled into the self-calibration
    /// (repeatable): more driving, smaller standard errors. The ARX model and the truth-based
    /// reference come from the first drive.
    #[arg(long = "also", value_name = "CSV")]
    also: Vec<PathBuf>,
    /// Fit against the true road (`z_r_true`, the old path, for comparison) instead of from the
    /// sensors alone.
    #[arg(long)]
    with_truth: bool,
    /// The corner to identify from a drive of several (`FL`, `FR`, `RL`, `RR`).
    #[arg(long)]
    corner: Option<String>,
    /// Geometric scale of the drive's roads (1 = full size, 0.2 for the paper's 1:5 rig car),
    /// written into the vehicle file.
    #[arg(long, default_value_t = 1.0)]
    road_scale: f64,
    /// Wheelbase, m (front to rear axle; the sensors cannot tell), written into the vehicle
    /// file for the rear-axle preview and the fused vehicle state.
    #[arg(long, default_value_t = 2.7)]
    wheelbase: f64,
    /// Track, m (left to right wheel), written into the vehicle file.
    #[arg(long, default_value_t = 1.55)]
    track: f64,
    /// Output vehicle TOML.
    #[arg(long)]
    out: PathBuf,
    /// Name written into the vehicle file (default: the file stem).
    #[arg(long)]
    name: Option<String>,
    /// ARX order nA.
    #[arg(long, default_value_t = 5)]
    na: usize,
    /// ARX order nB.
    #[arg(long, default_value_t = 5)]
    nb: usize,
    /// ARX extra delay d, samples.
    #[arg(long, default_value_t = 0)]
    delay: usize,
    /// Pre-filter cut-off for the ARX fit, Hz (0 disables the pre-filter).
    #[arg(long, default_value_t = 10.0)]
    prefilter_hz: f64,
    /// Share of the drive held out for the fit figure.
    #[arg(long, default_value_t = 0.3)]
    holdout: f64,
    /// ARX output: `def-plus-us` (z_def + z_us, as on the paper's rig) or `z-s`.
    #[arg(long, default_value = "def-plus-us")]
    output: String,
    #[command(flatten)]
    self_calib: SelfCalibArgs,
}

/// The self-calibration's knobs (defaults: `SelfCalibSettings::default()`, documented there).
#[derive(Args)]
struct SelfCalibArgs {
    /// Least driving time above walking pace the identification needs, s.
    #[arg(long, default_value_t = SelfCalibSettings::default().min_moving_s)]
    min_moving_s: f64,
    /// Walking pace, m/s: slower samples are not used for the wheel.
    #[arg(long, default_value_t = SelfCalibSettings::default().min_speed_mps)]
    min_speed: f64,
    /// Largest relative standard error accepted for m_s, m_us, k_s, k_t.
    #[arg(long, default_value_t = SelfCalibSettings::default().max_rel_std_err)]
    max_rel_std_err: f64,
    /// Block length of the jackknife standard errors, s of driving.
    #[arg(long, default_value_t = SelfCalibSettings::default().block_s)]
    block_s: f64,
    /// Smallest lag of the wheel equation's instruments, grid steps.
    #[arg(long, default_value_t = SelfCalibSettings::default().iv_first_lag)]
    iv_first_lag: usize,
    /// Number of instrument lags.
    #[arg(long, default_value_t = SelfCalibSettings::default().iv_lags)]
    iv_lags: usize,
    /// Spacing of the distance grid of the wheel equation, m of full-size road.
    #[arg(long, default_value_t = SelfCalibSettings::default().iv_grid_m)]
    iv_grid_m: f64,
    /// Half-width, m of full-size road, of the window the wheel fit's error spread is read
    /// over to weight its rows (0: unweighted; 10 halves the standard errors on stop-and-go
    /// drives of varying roughness, at a few per cent of bias).
    #[arg(long, default_value_t = SelfCalibSettings::default().iv_weight_window_m)]
    iv_weight_window_m: f64,
    /// Length of the filter that whitens the road's increments for its waviness, grid steps
    /// (0: the road taken as w = 2).
    #[arg(long, default_value_t = SelfCalibSettings::default().whiten_taps)]
    whiten_taps: usize,
    /// Window over which the wheel equation's increments lose their local mean, m of full-size
    /// road, so that the road's grades do not read in the wheel (0: kept).
    #[arg(long, default_value_t = SelfCalibSettings::default().grade_window_m)]
    grade_window_m: f64,
    /// Correct channels found out of step (up to ±3 samples) or a deflection of another scale,
    /// and write the correction to the vehicle file's sensors table (false: refuse such a drive).
    #[arg(long, default_value_t = SelfCalibSettings::default().correct_channels, action = clap::ArgAction::Set)]
    correct_channels: bool,
}

impl Default for SelfCalibArgs {
    fn default() -> Self {
        let d = SelfCalibSettings::default();
        SelfCalibArgs {
            min_moving_s: d.min_moving_s,
            min_speed: d.min_speed_mps,
            max_rel_std_err: d.max_rel_std_err,
            block_s: d.block_s,
            iv_first_lag: d.iv_first_lag,
            iv_lags: d.iv_lags,
            iv_grid_m: d.iv_grid_m,
            iv_weight_window_m: d.iv_weight_window_m,
            whiten_taps: d.whiten_taps,
            grade_window_m: d.grade_window_m,
            correct_channels: d.correct_channels,
        }
    }
}

impl SelfCalibArgs {
    /// The library's settings from the flags, for roads of geometric scale `road_scale`.
    fn settings(&self, road_scale: f64) -> SelfCalibSettings {
        SelfCalibSettings {
            road_scale,
            min_moving_s: self.min_moving_s,
            min_speed_mps: self.min_speed,
            max_rel_std_err: self.max_rel_std_err,
            block_s: self.block_s,
            iv_first_lag: self.iv_first_lag,
            iv_lags: self.iv_lags,
            iv_grid_m: self.iv_grid_m,
            iv_weight_window_m: self.iv_weight_window_m,
            whiten_taps: self.whiten_taps,
            grade_window_m: self.grade_window_m,
            correct_channels: self.correct_channels,
            ..SelfCalibSettings::default()
        }
    }
}

#[derive(Args)]
struct ReplayArgs {
    /// Drive CSV.
    drive: PathBuf,
    /// Vehicle preset or TOML (from `roadprof identify`).
    #[arg(long)]
    vehicle: String,
    /// Output estimate CSV (`-` for standard output).
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    methods: MethodArgs,
}

#[derive(Args)]
struct EvaluateArgs {
    /// Drive CSV with truth columns.
    drive: PathBuf,
    /// Vehicle preset or TOML.
    #[arg(long)]
    vehicle: String,
    /// Print JSON instead of the table.
    #[arg(long)]
    json: bool,
    /// Draw the report figures (SVG) into this directory.
    #[arg(long)]
    report: Option<PathBuf>,
    /// Run every observer × classifier combination and print one comparison table.
    #[arg(long)]
    compare: bool,
    /// Only this corner of a drive of several (`FL`, `FR`, `RL`, `RR`); default: every corner.
    #[arg(long)]
    corner: Option<String>,
    #[command(flatten)]
    methods: MethodArgs,
}

#[derive(Args)]
struct DemoArgs {
    /// Directory for the demo's drives, vehicle file and report.
    #[arg(long, default_value = "out/demo")]
    dir: PathBuf,
    /// Vehicle preset.
    #[arg(long, default_value = "sedan")]
    vehicle: String,
    /// Seed of the evaluated drive.
    #[arg(long, default_value_t = 2026)]
    seed: u64,
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Simulate(a) => cmd_simulate(&a),
        Command::Identify(a) => cmd_identify(&a),
        Command::Replay(a) => cmd_replay(&a),
        Command::Evaluate(a) => cmd_evaluate(&a),
        Command::Demo(a) => cmd_demo(&a),
        Command::Settings(a) => cmd_settings(&a),
        Command::Iri(a) => iri::cmd_iri(&a),
        Command::Segments(a) => cmd_segments(&a),
        Command::Up(a) => up::cmd_up(&a),
        Command::Tap(a) => tap::cmd_tap(&a),
        Command::Router(a) => fleet_map::cmd_router(&a),
        Command::Fleet(a) => fleet_map::cmd_fleet(&a),
        Command::Map(a) => fleet_map::cmd_map(&a),
        Command::ZenohConfig(a) => zenoh_config::cmd_zenoh_config(&a),
        Command::Service(a) => up::run_service(a),
    };
    if let Err(e) = result {
        eprintln!("roadprof: error: {e:#}");
        std::process::exit(1);
    }
}

/// A progress bar on a terminal, hidden otherwise.
pub fn progress(len: u64, what: &str) -> ProgressBar {
    if !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len);
    if let Ok(style) = ProgressStyle::with_template("{msg:>10} [{bar:40}] {percent:>3}% {eta}") {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_message(what.to_string());
    bar
}

fn parse_noise(text: &str, scale: f64) -> Result<SensorNoise> {
    let noise = roadprof_service::parse_noise(text)
        .map_err(|e| anyhow!("--noise {e}"))?
        .scaled(scale);
    noise
        .validate()
        .map_err(|e| anyhow!("--noise-scale {scale}: {e}"))?;
    Ok(noise)
}

/// The quick start's drives: 200 Hz out of a 1 kHz RK4.
fn quick_start_options(seed: u64, noise: SensorNoise) -> SimulationOptions {
    SimulationOptions {
        sample_rate_hz: 200.0,
        internal_rate_hz: 1000.0,
        noise,
        noise_seed: seed,
    }
}

/// Simulates one scenario (seed `options.noise_seed`, for the road and scenario choices too)
/// and writes CSV + sidecar.
fn simulate_to(
    scenario: &str,
    vehicle: &VehicleConfig,
    options: SimulationOptions,
    road: &ScenarioOptions,
    out: &Path,
    route: Option<&mut RouteDriver>,
) -> Result<()> {
    let seed = options.noise_seed;
    let (noise, rate, internal_rate) = (
        options.noise,
        options.sample_rate_hz,
        options.internal_rate_hz,
    );
    if !SCENARIO_NAMES.contains(&scenario) {
        bail!(
            "unknown scenario '{scenario}'; valid: {}",
            SCENARIO_NAMES.join(", ")
        );
    }
    let spec = build_scenario_with(scenario, vehicle, seed, road).map_err(|e| anyhow!("{e}"))?;
    let bar = progress(1000, scenario);
    let mut on_progress = |f: f64| bar.set_position((f * 1000.0) as u64);
    let drive = simulate(
        &spec,
        &vehicle.quarter_car,
        &options,
        Some(&mut on_progress),
    )
    .map_err(|e| anyhow!("{e}"))?;
    bar.finish_and_clear();
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let file = File::create(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut w = BufWriter::with_capacity(1 << 16, file);
    let positions = route.is_some();
    write_drive_on(&mut w, &drive, route)
        .with_context(|| format!("cannot write {}", out.display()))?;
    w.flush()?;
    let sidecar = serde_json::json!({
        "generator": concat!("roadprof ", env!("CARGO_PKG_VERSION")),
        "inputs": {
            "vehicle": vehicle,
            "noise": noise,
            "sample_rate_hz": rate,
            "internal_rate_hz": internal_rate,
            "integrator": "RK4",
            "columns": if positions {
                "t_s,v_mps,z_s,z_us,z_def,zdd_s,zdd_us,f_damper,lat_deg,lon_deg (measured) | z_r_true,class_true (truth)"
            } else {
                "t_s,v_mps,z_s,z_us,z_def,zdd_s,zdd_us,f_damper (measured) | z_r_true,class_true (truth)"
            },
        },
        "truth": { "scenario": spec, "seed": seed },
        "n_rows": drive.samples.len(),
    });
    let json_path = out.with_extension("json");
    std::fs::write(&json_path, serde_json::to_string_pretty(&sidecar)? + "\n")
        .with_context(|| format!("cannot write {}", json_path.display()))?;
    Ok(())
}

fn cmd_simulate(a: &SimulateArgs) -> Result<()> {
    let vehicle = config::load_vehicle(&a.vehicle)?;
    let noise = parse_noise(&a.noise, a.noise_scale)?;
    let road = parse_road_options(a)?;
    let mut route = if a.gnss_hz != 0.0 {
        Some(
            RouteDriver::new(parse_route(a.route.as_deref())?, a.gnss_hz)
                .map_err(|e| anyhow!("--gnss-hz: {e}"))?,
        )
    } else if a.route.is_some() {
        bail!("--route needs --gnss-hz (how often the car's position is fixed)");
    } else {
        None
    };
    simulate_to(
        &a.scenario,
        &vehicle,
        SimulationOptions {
            sample_rate_hz: a.rate,
            internal_rate_hz: a.internal_rate,
            noise,
            noise_seed: a.seed,
        },
        &road,
        &a.out,
        route.as_mut(),
    )?;
    eprintln!("wrote {} (+ .json sidecar)", a.out.display());
    Ok(())
}

/// `value ± se unit (truth-based fit: t, +x %)` for the identification report.
fn with_error(value: f64, se: f64, truth: Option<f64>, unit: &str, digits: usize) -> String {
    let mut out = format!("{value:.digits$} ± {se:.digits$} {unit}");
    if let Some(t) = truth {
        out += &format!(
            " (truth-based fit: {t:.digits$}, {:+.1} %)",
            100.0 * (value / t - 1.0)
        );
    }
    out
}

/// Identification of everything the estimators need, from one calibration drive: from the
/// sensor columns alone (default) or against the true road (`--with-truth`).
fn identify(a: &IdentifyArgs) -> Result<(VehicleConfig, String)> {
    let mut drives = read_drive_corners(&a.calib)?;
    let stats = drives.stats;
    let corner = a.corner.as_deref().map(parse_corner).transpose()?;
    let drive = drives.take(&a.calib, corner)?;
    let has_truth = drive.has_road_truth();
    if a.with_truth && !a.also.is_empty() {
        bail!(
            "--also pools drives into the self-calibration; --with-truth fits one drive against its true road"
        );
    }
    if a.with_truth && !has_truth {
        bail!(
            "{}: --with-truth needs the true road: column 'z_r_true' is missing or has gaps",
            a.calib.display()
        );
    }
    if !(a.road_scale.is_finite() && (1e-3..=1e3).contains(&a.road_scale)) {
        bail!("--road-scale {}: expected 0.001 .. 1000", a.road_scale);
    }
    let output = match a.output.as_str() {
        "def-plus-us" => OutputSignal::DeflectionPlusUnsprung,
        "z-s" => OutputSignal::SprungPosition,
        other => bail!("--output {other}: expected def-plus-us or z-s"),
    };
    let fs = drive.sample_rate_hz;
    let name = a.name.clone().unwrap_or_else(|| {
        a.out
            .file_stem()
            .map_or("vehicle".into(), |s| s.to_string_lossy().into_owned())
    });
    // The truth-based fit: the identification itself with --with-truth, else only a reference
    // (on the channels as the self-calibration corrected them).
    let truth_fit_of =
        |samples: &[DriveSample]| has_truth.then(|| identify_quarter_car(samples, fs));
    let mut text = String::new();
    use std::fmt::Write as _;
    let _ = writeln!(
        text,
        "identified from {} ({} rows, {} with missing values, {} Hz), {}",
        a.calib.display(),
        stats.rows,
        stats.missing_rows,
        fs,
        if a.with_truth {
            "against the true road (--with-truth)"
        } else {
            "from the sensor columns alone"
        }
    );
    let (params, noise, sensors) = if a.with_truth {
        let qc = match truth_fit_of(&drive.samples) {
            Some(Ok(qc)) => qc,
            Some(Err(e)) => bail!("quarter-car fit: {e}"),
            None => bail!("quarter-car fit: no true road"),
        };
        let p = &qc.params;
        let _ = writeln!(
            text,
            "quarter car: m_s {:.2} kg, m_us {:.3} kg, k_s {:.0} N/m, k_t {:.0} N/m, c {:.1} N·s/m",
            p.m_s_kg, p.m_us_kg, p.k_s_n_per_m, p.k_t_n_per_m, p.c_nominal_ns_per_m
        );
        let _ = writeln!(
            text,
            "fit R²: sprung {:.4}, tyre {:.4}, damper {:.4}; k_s cross-check from the tyre equation {:.0} N/m",
            qc.sprung_fit.r_squared,
            qc.tyre_fit.r_squared,
            qc.damper_fit.r_squared,
            qc.k_s_from_tyre_n_per_m
        );
        (qc.params, qc.noise, SensorAlignment::IDENTITY)
    } else {
        let settings = a.self_calib.settings(a.road_scale);
        let mut more = Vec::with_capacity(a.also.len());
        for path in &a.also {
            let mut d = read_drive_corners(path)?;
            let d = d.take(path, corner)?;
            if (d.sample_rate_hz - fs).abs() > 1e-6 * fs {
                bail!(
                    "{}: sample rate {} Hz, but {} has {fs} Hz: pooled drives must share it",
                    path.display(),
                    d.sample_rate_hz,
                    a.calib.display()
                );
            }
            more.push(d);
        }
        let mut pooled: Vec<&[DriveSample]> = vec![&drive.samples];
        pooled.extend(more.iter().map(|d| d.samples.as_slice()));
        let what = if a.also.is_empty() {
            a.calib.display().to_string()
        } else {
            let _ = writeln!(
                text,
                "pooled with {} more drive(s): {}",
                a.also.len(),
                a.also
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            );
            format!("{} (+ {} pooled)", a.calib.display(), a.also.len())
        };
        let sc =
            self_calibrate_pooled(&pooled, fs, &settings).map_err(|e| anyhow!("{what}: {e}"))?;
        let truth_fit = truth_fit_of(&sc.sensors.applied_to(&drive.samples, fs));
        let t = match &truth_fit {
            Some(Ok(t)) => Some(&t.params),
            _ => None,
        };
        let rows = [
            ("m_s ", &sc.m_s, t.map(|t| t.m_s_kg), "kg", 2, ""),
            ("m_us", &sc.m_us, t.map(|t| t.m_us_kg), "kg", 3, ""),
            ("k_s ", &sc.k_s, t.map(|t| t.k_s_n_per_m), "N/m", 0, ""),
            ("k_t ", &sc.k_t, t.map(|t| t.k_t_n_per_m), "N/m", 0, ""),
            (
                "c   ",
                &sc.c,
                t.map(|t| t.c_nominal_ns_per_m),
                "N·s/m",
                1,
                " (the drive's mean damping)",
            ),
        ];
        for (name, e, truth, unit, digits, note) in rows {
            let _ = writeln!(
                text,
                "{name} {}{note}",
                with_error(e.value, e.std_err, truth, unit, digits)
            );
        }
        let _ = writeln!(
            text,
            "fit: sprung R² {:.4}, damper R² {:.4}; wheel: instrumental variables on {} rows ({:.1} s above walking pace), {}",
            sc.sprung_fit.r_squared,
            sc.damper_fit.r_squared,
            sc.wheel_rows,
            sc.moving_s,
            match sc.road_waviness {
                Some(w) => format!("the road's increments whitened for a waviness of {w:.2}"),
                None if a.self_calib.whiten_taps == 0 => {
                    "the road taken as waviness 2 (whitening off)".into()
                }
                None => "the road's increments white (waviness 2)".into(),
            }
        );
        if !sc.sensors.is_identity() {
            let _ = writeln!(
                text,
                "channels corrected before the fit (written to [sensors], applied to every drive): {}",
                sc.sensors.describe(fs)
            );
        }
        if let Some(Err(e)) = &truth_fit {
            let _ = writeln!(text, "(truth-based reference fit failed: {e})");
        }
        (sc.params, sc.noise, sc.sensors)
    };
    let mut vehicle = VehicleConfig {
        name,
        sample_rate_hz: fs,
        road_scale: a.road_scale,
        quarter_car: params,
        noise,
        arx: None,
        wheelbase_m: a.wheelbase,
        track_m: a.track,
        sensors,
    };
    vehicle
        .validate()
        .map_err(|e| anyhow!("identified vehicle: {e}"))?;
    let p = &vehicle.quarter_car;
    let (body, wheel) = p.natural_frequencies_hz();
    let _ = writeln!(
        text,
        "modes: body {body:.2} Hz, wheel {wheel:.2} Hz; sensor noise (std per sample): positions {:.3e} m, accelerations {:.3e} m/s², force {:.3} N",
        vehicle.noise.pos_m, vehicle.noise.acc_mps2, vehicle.noise.force_n
    );

    // The paper observer's ARX model: its input is the true road with --with-truth, else the
    // Kalman road estimate of the self-calibrated car.
    let u: Vec<f64> = if a.with_truth {
        drive
            .samples
            .iter()
            .map(|s| s.z_r_true_m.unwrap_or(f64::NAN))
            .collect()
    } else {
        kalman_road(&vehicle, &drive.samples, &KalmanSettings::default())
            .map_err(|e| anyhow!("Kalman road for the ARX fit: {e}"))?
    };
    let y: Vec<f64> = vehicle
        .sensors
        .applied_to(&drive.samples, fs)
        .iter()
        .map(|s| output.of(&s.m))
        .collect();
    let settings = ArxSettings {
        n_a: a.na,
        n_b: a.nb,
        d: a.delay,
        prefilter: (a.prefilter_hz > 0.0).then_some(Prefilter {
            order: 4,
            cutoff_hz: a.prefilter_hz,
        }),
        holdout_fraction: a.holdout,
        output,
    };
    let arx = match identify_arx(&u, &y, fs, &settings) {
        Ok(fit) => fit,
        Err(e) => {
            // Say which lower order would have worked (an over-sized model on clean data
            // typically gets a spurious unstable pole-zero pair).
            let hint = (1..a.na.min(a.nb))
                .rev()
                .find_map(|n| {
                    let lower = ArxSettings { n_a: n, n_b: n, ..settings };
                    identify_arx(&u, &y, fs, &lower).ok().map(|fit| {
                        format!(
                            "ARX nA={n} nB={n} is stable with {:.2} % held-out fit: rerun with --na {n} --nb {n}",
                            fit.fit_percent_holdout
                        )
                    })
                })
                .unwrap_or_else(|| "no lower order is stable".into());
            if a.with_truth {
                // The paper's rig procedure: the ARX model is what it is run for.
                bail!("ARX fit of {}: {e}; {hint}", a.calib.display());
            }
            // The self-calibrated quarter car is the result; an ARX fit of its own road
            // estimate is only the paper observer's model, which the quarter car also gives.
            let _ = writeln!(
                text,
                "ARX nA={} nB={} d={} of the Kalman road estimate not written: {e}; the paper observer will use the ARX model of the identified quarter car ({hint})",
                a.na, a.nb, a.delay
            );
            return Ok((vehicle, text));
        }
    };
    let _ = writeln!(
        text,
        "ARX nA={} nB={} d={} (input: {}): fit {:.2} % on held-out data ({:.2} % on training data)",
        a.na,
        a.nb,
        a.delay,
        if a.with_truth {
            "z_r_true"
        } else {
            "the Kalman road estimate"
        },
        arx.fit_percent_holdout,
        arx.fit_percent_train
    );
    let poles: Vec<String> = arx
        .poles
        .iter()
        .map(|(re, im)| format!("{re:.4}{im:+.4}i (|z|={:.4})", re.hypot(*im)))
        .collect();
    let _ = writeln!(text, "ARX poles: {}", poles.join(", "));
    vehicle.arx = Some(arx.model.clone());
    Ok((vehicle, text))
}

fn cmd_identify(a: &IdentifyArgs) -> Result<()> {
    let (vehicle, text) = identify(a)?;
    print!("{text}");
    config::save_vehicle(&a.out, &vehicle, &text)?;
    eprintln!("wrote {}", a.out.display());
    Ok(())
}

/// The sample rate of a drive from its first rows; the vehicle's when there are too few.
fn drive_rate(samples: &[DriveSample], vehicle: &VehicleConfig) -> f64 {
    Drive::rate_from_time(&samples[..samples.len().min(RATE_PROBE_ROWS)])
        .unwrap_or(vehicle.sample_rate_hz)
}

fn cmd_replay(a: &ReplayArgs) -> Result<()> {
    let vehicle = config::load_vehicle(&a.vehicle)?;
    let (observer, classifier, settings) = a.methods.resolve()?;
    // The estimates are written without the truth: it is not parsed.
    let mut reader = DriveReader::open(&a.drive)?.without_truth();
    // The first rows fix the sample rate the estimators are designed for (from the first
    // corner's rows in them, for a drive of several corners).
    let head = head_rows(&mut reader)?;
    let probe = first_corner_samples(&head);
    let vehicle = vehicle.at_rate(drive_rate(&probe, &vehicle));
    let sink: Box<dyn Write + Send> = if a.out.as_os_str() == "-" {
        Box::new(std::io::stdout())
    } else {
        let f =
            File::create(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?;
        Box::new(f)
    };
    let sink = BufWriter::with_capacity(1 << 16, sink);
    let multi = reader.has_corner_column();
    // A drive of several corners keeps its corner column; each corner has its own estimators
    // and its rows come out in the order its estimates are due.
    let writer = if multi {
        EstimateWriter::with_corner_and_preview_columns(sink)?
    } else {
        EstimateWriter::new(sink)?
    };
    // The numbers are formatted on another core, beside the estimators.
    let mut writer = WriteBehind::spawn(writer);
    // Rear-axle preview: each front corner's road on its odometer, read by the rear corner of
    // its side a wheelbase behind.
    let behind_span_m = vehicle.wheelbase_m + 20.0;
    let mut fronts: [Option<RoadBehind>; 2] = [None, None];
    // The fused vehicle class needs the rear wheels' later pass over each position: the rows of
    // a drive of several corners are held and written at the end.
    let mut held: Vec<(Corner, Estimate, Option<f64>, f64)> = Vec::new();
    let mut evidence: [CornerEvidence; MAX_CORNERS] = Default::default();
    let wheelbase_m = vehicle.wheelbase_m;
    // An estimate of a corner at odometer `x`: written at once for a single corner; for several,
    // held for the end with its class evidence at its road position (a rear wheel is a
    // wheelbase behind the front axle).
    let emit = |held: &mut Vec<(Corner, Estimate, Option<f64>, f64)>,
                evidence: &mut [CornerEvidence; MAX_CORNERS],
                writer: &mut WriteBehind<_>,
                (corner, e, preview, x): (Corner, Estimate, Option<f64>, f64)|
     -> std::io::Result<()> {
        if !multi {
            return writer.write(&e);
        }
        let road_x = if corner.index() < 2 {
            x
        } else {
            x - wheelbase_m
        };
        evidence[corner.index()].push(road_x, e.roughness.gd_n0_m3);
        held.push((corner, e, preview, x));
        Ok(())
    };
    let mut corners: [Option<CornerReplay>; MAX_CORNERS] = Default::default();
    let size = std::fs::metadata(&a.drive).map(|m| m.len()).unwrap_or(0);
    let bar = progress(size / 110 + 1, "replay");
    let started = Instant::now();
    let mut rows = 0u64;
    let mut head = head.into_iter();
    // The CSV is parsed on a second core, beside the estimators.
    let mut feed = ReadAhead::spawn(reader);
    // Designed once, while the rows are read ahead; every corner starts from these designs.
    let design = methods::PipelineDesign::new(observer, classifier, &vehicle, &settings)
        .map_err(|e| anyhow!("{e}"))?;
    while let Some((corner, sample)) = match head.next() {
        Some(row) => Some(row),
        None => feed.next_row()?,
    } {
        let slot = &mut corners[corner.map_or(0, Corner::index)];
        if slot.is_none() {
            *slot = Some(CornerReplay {
                pipeline: design.pipeline(),
                rows: 0,
                last_t_s: f64::NAN,
                odometer: Odometer::default(),
            });
        }
        let Some(c) = slot else { continue };
        c.rows += 1;
        c.last_t_s = sample.m.t_s;
        if let Some(e) = c.pipeline.push(&sample.m) {
            let corner = corner.unwrap_or(Corner::FL);
            let preview = c.preview(corner, &e, &mut fronts, vehicle.wheelbase_m, behind_span_m);
            emit(
                &mut held,
                &mut evidence,
                &mut writer,
                (corner, e, preview, c.odometer.distance_m()),
            )
            .with_context(|| format!("cannot write {}", a.out.display()))?;
        }
        rows += 1;
        if rows.is_multiple_of(8192) {
            bar.set_position(rows);
        }
    }
    let mut io_err = None;
    for (corner, c) in Corner::ALL.into_iter().zip(&mut corners) {
        if let Some(c) = c {
            let mut rest = Vec::new();
            c.pipeline.finish(&mut |e| rest.push(e));
            for e in rest {
                let preview =
                    c.preview(corner, &e, &mut fronts, vehicle.wheelbase_m, behind_span_m);
                let row = (corner, e, preview, c.odometer.distance_m());
                if let Err(err) = emit(&mut held, &mut evidence, &mut writer, row) {
                    io_err.get_or_insert(err);
                }
            }
        }
    }
    if let Some(err) = io_err {
        return Err(err).with_context(|| format!("cannot write {}", a.out.display()));
    }
    // Every row of a drive of several corners gets the class fused at the front axle's
    // position (the row's odometer): both tracks, and the rear wheels a wheelbase later.
    for (corner, e, preview, x) in &held {
        let vehicle_class = fused_class(&evidence, *x, 0.5);
        writer
            .write_corner_preview(*corner, e, *preview, vehicle_class)
            .with_context(|| format!("cannot write {}", a.out.display()))?;
    }
    writer
        .finish()
        .with_context(|| format!("cannot write {}", a.out.display()))?;
    bar.finish_and_clear();
    if rows == 0 {
        bail!("{}: no data rows after the header", a.drive.display());
    }
    let secs = started.elapsed().as_secs_f64();
    let read = feed
        .finish()
        .map(|r| r.stats())
        .ok_or_else(|| anyhow!("{}: the reading thread failed", a.drive.display()))?;
    let (mut missing, mut resets, mut lag, mut moving_stops) = (0, 0, 0, 0);
    let mut biases = Vec::new();
    for (corner, c) in Corner::ALL.into_iter().zip(&corners) {
        let Some(c) = c else { continue };
        let health = c.pipeline.observer().health();
        missing += health.missing_samples;
        resets += health.resets;
        moving_stops += health.moving_stops;
        lag = c.pipeline.lag_samples();
        if let Some(b) = c.pipeline.observer().body_accel_bias_mps2()
            && b != 0.0
        {
            biases.push(if multi {
                format!("corner {} {b:+.4}", corner.name())
            } else {
                format!("{b:+.4}")
            });
        }
    }
    eprintln!(
        "replayed {rows} samples ({observer}/{classifier}, look-ahead {:.3} s) in {secs:.3} s = {:.0} samples/s; missing observations: {}, observer resets: {}",
        lag as f64 / vehicle.sample_rate_hz,
        rows as f64 / secs.max(1e-9),
        read.missing_rows.max(missing),
        resets
    );
    if !biases.is_empty() {
        eprintln!(
            "body accelerometer bias read off the stops and taken off, m/s²: {}",
            biases.join(", ")
        );
    }
    if moving_stops > 0 {
        eprintln!("{}: {moving_stops}", evaluate::MOVING_STOPS);
    }
    if multi {
        report_corners(&corners, vehicle.sample_rate_hz);
    }
    Ok(())
}

/// One corner of a replay: its estimators and what it has read.
struct CornerReplay {
    pipeline: roadprof_estimator::pipeline::Pipeline,
    rows: u64,
    last_t_s: f64,
    odometer: Odometer,
}

impl CornerReplay {
    /// Advances this corner's odometer to estimate `e`; a front corner stores its road for the
    /// rear of its side, a rear corner reads the road under it (`None` for front corners and
    /// where the front has not been there yet, or no longer holds it).
    fn preview(
        &mut self,
        corner: Corner,
        e: &Estimate,
        fronts: &mut [Option<RoadBehind>; 2],
        wheelbase_m: f64,
        span_m: f64,
    ) -> Option<f64> {
        let x = self.odometer.advance(e.t_s, e.v_mps);
        let side = corner.index() % 2;
        if corner.index() < 2 {
            let behind = match &mut fronts[side] {
                Some(b) => b,
                empty => empty.insert(RoadBehind::new(0.05, span_m).ok()?),
            };
            if e.road.valid {
                behind.push(x, e.road.z_r_hat_m);
            }
            None
        } else {
            fronts[side].as_ref()?.at(x - wheelbase_m)
        }
    }
}

/// Prints the rows of each corner of a multi-corner replay, and which corners end early.
fn report_corners(corners: &[Option<CornerReplay>; MAX_CORNERS], rate_hz: f64) {
    let last = corners
        .iter()
        .flatten()
        .map(|c| c.last_t_s)
        .fold(f64::NEG_INFINITY, f64::max);
    for (corner, c) in Corner::ALL.into_iter().zip(corners) {
        let Some(c) = c else { continue };
        let early = if ends_early(c.last_t_s, last, rate_hz) {
            format!(
                "; ends at t_s = {} s, {:.3} s before the last corner",
                c.last_t_s,
                last - c.last_t_s
            )
        } else {
            String::new()
        };
        eprintln!("  corner {}: {} rows{early}", corner.name(), c.rows);
    }
}

fn cmd_evaluate(a: &EvaluateArgs) -> Result<()> {
    let vehicle = config::load_vehicle(&a.vehicle)?;
    let (observer, classifier, settings) = a.methods.resolve()?;
    let mut drives = read_drive_corners(&a.drive)?;
    if let Some(name) = &a.corner {
        let corner = parse_corner(name)?;
        drives.keep(&a.drive, corner)?;
    }
    let stats = drives.stats;
    for line in drives.early_ends() {
        eprintln!("{}: {line}", a.drive.display());
    }
    // One corner: the table (or JSON) of that drive; several: one per corner, in corner order.
    let several = drives.drives.len() > 1;
    let mut json = serde_json::Map::new();
    for (corner, drive) in &drives.drives {
        let name = corner.map_or("-", Corner::name);
        let vehicle = vehicle.at_rate(drive_rate(&drive.samples, &vehicle));
        if several && !a.json {
            println!("corner {name}");
        }
        if a.compare {
            let rows = evaluate::compare(drive, &vehicle, &settings)?;
            if a.json {
                json.insert(name.into(), serde_json::to_value(&rows)?);
            } else {
                print!("{}", evaluate::format_comparison(&rows));
            }
            continue;
        }
        let run = evaluate::run(drive, &vehicle, observer, classifier, &settings, true)?;
        let corner_stats = ReadStats {
            rows: drive.samples.len() as u64,
            missing_rows: if several {
                drive.samples.iter().filter(|s| !s.m.is_complete()).count() as u64
            } else {
                stats.missing_rows
            },
        };
        if a.json {
            json.insert(name.into(), run.summary_json(&a.drive, corner_stats));
        } else {
            print!("{}", run.summary_text(&a.drive, corner_stats));
        }
        if let Some(dir) = &a.report {
            let dir = if several { dir.join(name) } else { dir.clone() };
            let files = report::write_report(&dir, drive, &run)?;
            eprintln!("report: {} figures in {}", files.len(), dir.display());
        }
    }
    if a.json {
        let out = if several {
            serde_json::json!({ "drive": a.drive.display().to_string(), "corners": json })
        } else {
            json.into_iter()
                .next()
                .map_or(serde_json::Value::Null, |(_, one)| one)
        };
        println!("{}", serde_json::to_string_pretty(&out)?);
    }
    Ok(())
}

fn cmd_segments(a: &SegmentsArgs) -> Result<()> {
    let vehicle = config::load_vehicle(&a.vehicle)?;
    let (observer, classifier, settings) = a.methods.resolve()?;
    let drives = read_drive_corners(&a.drive)?;
    for line in drives.early_ends() {
        eprintln!("{}: {line}", a.drive.display());
    }
    let sink: Box<dyn Write> = if a.out.as_os_str() == "-" {
        Box::new(std::io::stdout().lock())
    } else {
        Box::new(
            File::create(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?,
        )
    };
    let mut sink = BufWriter::new(sink);
    let vehicle_for = |d: &Drive| vehicle.at_rate(drive_rate(&d.samples, &vehicle));
    let methods = segments::Methods {
        observer,
        classifier,
        settings: &settings,
    };
    let rows = segments::write_segments(&drives, &vehicle_for, &methods, a.length, &mut sink)?;
    eprintln!(
        "{rows} segments of {} m from {} ({})",
        a.length,
        a.drive.display(),
        drives.names()
    );
    Ok(())
}

/// A corner name given on the command line.
fn parse_corner(name: &str) -> Result<Corner> {
    Corner::from_name(name).ok_or_else(|| anyhow!("--corner {name}: expected FL, FR, RL or RR"))
}

fn cmd_demo(a: &DemoArgs) -> Result<()> {
    std::fs::create_dir_all(&a.dir)
        .with_context(|| format!("cannot create {}", a.dir.display()))?;
    let preset = config::load_vehicle(&a.vehicle)?;
    let noise = SensorNoise::REALISTIC;
    let calib = a.dir.join("calibration.csv");
    let drive_path = a.dir.join("random-iso.csv");
    let vehicle_path = a.dir.join("vehicle.toml");
    println!(
        "1/4 simulating a calibration drive of '{}' with realistic sensor noise -> {}",
        a.vehicle,
        calib.display()
    );
    simulate_to(
        "calibration",
        &preset,
        quick_start_options(a.seed.wrapping_add(1), noise),
        &ScenarioOptions::default(),
        &calib,
        None,
    )?;
    println!("2/4 identifying the car from it (nothing taken from the simulator's parameters)");
    let (vehicle, text) = identify(&IdentifyArgs {
        calib: calib.clone(),
        also: Vec::new(),
        out: vehicle_path.clone(),
        name: Some(format!("{} (identified)", a.vehicle)),
        with_truth: false,
        corner: None,
        road_scale: preset.road_scale,
        wheelbase: preset.wheelbase_m,
        track: preset.track_m,
        na: 5,
        nb: 5,
        delay: 0,
        prefilter_hz: 10.0,
        holdout: 0.3,
        output: "def-plus-us".into(),
        self_calib: SelfCalibArgs::default(),
    })?;
    for line in text.lines() {
        println!("    {line}");
    }
    config::save_vehicle(&vehicle_path, &vehicle, &text)?;
    println!(
        "3/4 simulating a random ISO A-F drive at 30 km/h (260 s, seed {}) -> {}",
        a.seed,
        drive_path.display()
    );
    simulate_to(
        "random-iso",
        &preset,
        quick_start_options(a.seed, noise),
        &ScenarioOptions::default(),
        &drive_path,
        None,
    )?;
    let (drive, stats) = read_drive(&drive_path)?;
    println!("4/4 evaluating every method on it\n");
    let settings = MethodSettings::default();
    let rows = evaluate::compare(&drive, &vehicle, &settings)?;
    print!("{}", evaluate::format_comparison(&rows));
    let run = evaluate::run(
        &drive,
        &vehicle,
        methods::ObserverMethod::default(),
        methods::ClassifierMethod::default(),
        &settings,
        true,
    )?;
    println!();
    print!("{}", run.summary_text(&drive_path, stats));
    let report_dir = a.dir.join("report");
    let files = report::write_report(&report_dir, &drive, &run)?;
    println!(
        "\nreport: {} SVG figures in {}",
        files.len(),
        report_dir.display()
    );
    Ok(())
}

fn cmd_settings(a: &SettingsArgs) -> Result<()> {
    let settings = config::load_settings(a.config.as_deref(), &a.overrides)?;
    print!(
        "{}",
        toml::to_string(&settings).context("cannot encode settings")?
    );
    Ok(())
}
