//! Noise-robust road observer: a Kalman filter on the quarter-car state augmented with the road
//! height, with an optional steady-state fixed-lag smoother for the road.
//!
//! # Model
//! State x = [z_s, ż_s, z_us, ż_us, z_lo, z_hi, ∫z_hi, b_us, δ, a_al] (m, m/s, m·s; the
//! sensors' offsets in m/s² and m, see below; the alignment's acceleration in m/s²: heights
//! are relative to the road's grades, crests and sags, whose acceleration acts on both masses
//! as an inertial force; `alignment_accel_sd_mps2`, 0 by default, keeps it at zero). The
//! measured damper force F enters as a known input, so the model stays linear and exact
//! whatever the damper does (semi-active switching, non-linear characteristics): the two
//! equations of motion
//!
//! ```text
//! m_s  z̈_s  = −k_s (z_s − z_us) − F
//! m_us z̈_us =  k_s (z_s − z_us) + F − k_t (z_us − z_r),      z_r = z_lo + z_hi
//! ```
//!
//! The road prior is shaped after ISO 8608 with w = 2: its slope is white in distance, so driven
//! at speed v the height is integrated white noise of intensity q = 2π² n0² Gd(n0) v (one-sided
//! temporal PSD Gd(n0) n0² v / f², the ISO spectrum at f = n v). Two parts with different
//! Gd(n0) are summed:
//! - z_lo, the long wavelengths: ż_lo = −2π n_c v z_lo + w_lo at a typical road's level (class
//!   D), with a first-order cut at the ISO band's lower edge n_c that keeps it stationary. This
//!   is what pins the wavelengths double-integrated accelerations cannot.
//! - z_hi = s/(s + β)² · w_hi with β = 2π n_d v, the detail above n_d (the classifier's band),
//!   at the roughest class's level (H): there the prior should regularise as little as
//!   possible. With a single prior at the true class the estimate of an ISO road is shrunk by
//!   ≈ 14 % of its band power at 4 m/s (the model's white road rate is less predictable than
//!   the real road); with the detail prior the error is ≈ 1 % (≈ 5 % on class A, where the
//!   sensor noise takes over), and the strictly causal filter loses only 2–8 %.
//!
//! Both intensities and poles scale with speed.
//!
//! Measurements y = [z̈_s, z̈_us, z_def] = H x + D F + [0, b_us, δ] + noise (the accelerometers
//! and the deflection sensor, the sensors a production semi-active car has; absolute positions
//! are not used). Noise levels come from the vehicle's [`crate::vehicle::SensorNoise`].
//!
//! # Sensor offsets
//! The model is written about the static equilibrium, where a real corner's channels do not
//! read zero: a ride-height sensor has its zero wherever it was fitted, a payload sags the
//! suspension (3.7 cm for 110 kg on a 29.5 kN/m spring), accelerometers carry a bias. The
//! absolute level of the car and the road is pinned only by the long-wavelength road prior, so
//! an offset the model cannot explain floats that level: 5 mm on the deflection floated the
//! road by metres. The wheel accelerometer's offset b_us and the deflection's δ are therefore
//! states, random walks of [`SensorOffsetModel`]'s rates. A load cell's offset needs no state
//! of its own: the model uses k_s z_def + F, so it is k_s δ. Nor does the body accelerometer's
//! get one: in the body's equation it is k_s δ / m_s, and as a state of its own it made a pair
//! with δ that only the wheel's equation tells apart. The pair wandered into the road's band
//! (a rear wheel's preview of the front's road: 6 → 24 % error above 1 Hz). δ takes it instead;
//! the class holds, but the profile's level is then held by the road prior alone: a bias b
//! floats it by about b/α², α the long-wavelength prior's corner in rad/s, as the road's own
//! vertical acceleration on a crest would (the two are one signal to these sensors while the
//! car moves; see `docs/results.md`). Where it stands they are not: the body does not
//! accelerate there, so the channel's mean over the stops (each from its settling on, and only
//! where the wheel accelerometer reads as little motion as the body's: a speed channel reading
//! zero while the car drives is no stop) is the bias, and once it is clearly away from zero it
//! is taken off the channel
//! ([`SensorOffsetModel::standstill_below_mps`]). Its precision is that of a mean of a few
//! seconds of noise, about 1e-3 m/s², so the level comes back near, not to, an unbiased
//! sensor's. The offsets are unknown at a start: for its first
//! [`SensorOffsetModel::learn_s`] and after every reset the filter runs its covariance sample by
//! sample from the steady state's with the offsets' spreads added, and finds a payload's sag
//! within a second; then the steady-state gains take over.
//!
//! # Discretisation
//! Exact for the road noise (Van Loan) and first-order-hold for the force, which changes a lot
//! within one sample at the wheel-hop frequency (a zero-order hold would be a half-sample delay
//! of a ≈ 100 N signal, far above the 2 N sensor noise). The prediction into sample k therefore
//! uses F_{k−1} and F_k and runs when sample k arrives. The force noise is entered into the
//! process noise and the measurement noise as if independent (its small cross-correlation is
//! neglected; with 2 N on a 315 kg body it is below the accelerometer noise).
//!
//! # Gains
//! Steady-state gains are computed at construction on a log-spaced speed grid by solving the
//! discrete algebraic Riccati equation with the structure-preserving doubling algorithm
//! ([`solve_filter_dare`]), in coordinates where the suspension and tyre deflections are states
//! of their own (the absolute heights share a large, poorly known common part); per sample the
//! gains of the two neighbouring grid speeds are interpolated linearly (in log speed), so the
//! per-sample path is a few small fixed-size matrix-vector products and never allocates. A step
//! in `t_s` of more than 1.5 sample periods counts as missing samples: up to two are predicted
//! through, a longer gap restarts the state.
//!
//! # Fixed-lag smoother
//! For a stationary filter the fixed-lag smoother is an FIR on the innovations (Anderson &
//! Moore): x̂_{j|k} = x̂_{j|j−1} + Σ_{i=0}^{k−j} Σ⁽ⁱ⁾ Hᵀ S⁻¹ ν_{j+i}, with Σ⁽⁰⁾ = P (prior
//! covariance) and Σ⁽ⁱ⁺¹⁾ = Σ⁽ⁱ⁾ [Φ (I − K H)]ᵀ. Only the road row is needed, so per sample the
//! smoother costs 3 (L + 1) multiply-adds per neighbouring grid speed. `finish` flushes the last
//! L samples with the innovations that exist (fewer terms, i.e. smoothly tending to the filter).
//!
//! # Health
//! A sample with a non-finite channel the filter needs is a missing observation: predict only
//! (the force is held), the output is flagged invalid and counted. Divergence — a non-finite
//! state, or the normalised innovation squared above `divergence_nis` for `divergence_samples`
//! consecutive samples — resets the state (and forgets the offsets) and is counted; outputs stay
//! invalid for `settle_s` after the start and after every reset. A long gap in the data also
//! restarts the state but keeps the offsets: the sensors did not change.

use std::sync::Arc;

use nalgebra::{DMatrix, SMatrix, SVector};

use crate::drive::Measurement;
use crate::dsp::LogGrid;
use crate::dsp::expm::expm;
use crate::error::{EstimatorError, Result, check_range};
use crate::fnv::Fnv1a;
use crate::iso8608::{DEFAULT_BAND_CYCLES_PER_M, N0_CYCLES_PER_M};
use crate::observe::gap::{GapWatch, MAX_PREDICTED_GAP};
use crate::observe::mass_adapt::{MassAdaptSettings, MassAdapter};
use crate::observe::wheel_refit::WheelRefitSettings;
use crate::pipeline::{ObserverHealth, RoadObserver, RoadOutput};
use crate::vehicle::{QuarterCarParams, SensorNoise, VehicleConfig};

/// Complex numbers of the observer's frequency response.
type Complex = nalgebra::Complex<f64>;

/// Number of states: z_s, ż_s, z_us, ż_us, z_lo, z_hi, ∫z_hi (road = z_lo + z_hi), then the
/// sensors' offsets b_us, δ, then the road's alignment acceleration a_al.
pub const N_STATES: usize = 10;
/// Number of measurements: z̈_s, z̈_us, z_def.
pub const N_MEAS: usize = 3;
/// Index of the road's long-wavelength part z_lo in the state vector.
pub const ROAD_LO: usize = 4;
/// Index of the road's detail part z_hi in the state vector.
pub const ROAD_HI: usize = 5;
/// Index of the integral of z_hi (second state of its shaping filter).
pub const ROAD_HI_INT: usize = 6;
/// Index of the wheel accelerometer's offset b_us, m/s² (it reads z̈_us + b_us).
pub const OFFSET_ZDD_US: usize = 7;
/// Index of the deflection sensor's offset δ, m (it reads z_s − z_us + δ).
pub const OFFSET_Z_DEF: usize = 8;
/// Index of the vertical acceleration a_al the road's alignment (grades, crests, sags) gives the
/// whole car, m/s²; the heights are relative to the alignment.
pub const ALIGNMENT_ACC: usize = 9;
/// The offset states, in the state vector's order.
const OFFSET_STATES: [usize; 2] = [OFFSET_ZDD_US, OFFSET_Z_DEF];

type Mat5 = SMatrix<f64, N_STATES, N_STATES>;
// (named for the original five states; sized by N_STATES)
type Mat3 = SMatrix<f64, N_MEAS, N_MEAS>;
type Mat53 = SMatrix<f64, N_STATES, N_MEAS>;
type Mat35 = SMatrix<f64, N_MEAS, N_STATES>;
type Vec5 = SVector<f64, N_STATES>;
type Vec3 = SVector<f64, N_MEAS>;

/// Settings of the Kalman road observer, physical units.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KalmanSettings {
    /// Gd(n0) of the road prior's long-wavelength part, m³ (scaled by the vehicle's
    /// `road_scale`). Default 1024e-6, ISO class D, the geometric middle of A–H: it pins the
    /// wavelengths the double-integrated accelerations cannot (drift), where a typical road is
    /// the best guess.
    pub prior_gd_n0_m3: f64,
    /// Gd(n0) of the road prior's detail part above `detail_from_cycles_per_m`, m³. Default
    /// 262144e-6, ISO class H, the roughest: there the prior regularises as little as possible
    /// and the filter follows the sensors wherever they see the road above their noise. A prior
    /// at the true class shrinks the estimate (the model's white road rate is less predictable
    /// than an ISO road's): ≈ 14 % of the band power at 4 m/s on class D, against ≈ 1 % on D and
    /// ≈ 5 % on A (where the sensor noise takes over) with the class-H detail prior.
    pub detail_gd_n0_m3: f64,
    /// Where the detail prior takes over, cycles/m (default 0.25, the lower edge of the spatial
    /// classifier's band); below about a quarter of it the long-wavelength prior rules.
    pub detail_from_cycles_per_m: f64,
    /// Low-frequency cut of the long-wavelength prior, cycles/m (default 0.01, the ISO analysis
    /// band's lower edge): keeps the integrated white noise stationary.
    pub low_cut_cycles_per_m: f64,
    /// Standard deviation of the vertical acceleration the road's alignment (grades, crests,
    /// sags) gives the car, m/s² (default 0: level roads). On a crest or sag of curvature κ the
    /// accelerometers read v²κ, and v̇·G when the speed changes on a grade G: tenths of a m/s²
    /// for seconds, which the stationary road prior cannot follow, so it leaks into the road's
    /// long octaves. With 0.03 the realworld suite's `hills` drives (grades to ±8 %) read
    /// +0.9 points and its offset sensors +0.5, but the highway −0.1, patchy roads −0.3 and
    /// the team's 30 km/h drive −0.24 (docs/results.md): for hilly regions, not the default.
    /// Its estimate follows a drive's true alignment acceleration about 3 s late, at about 60 %
    /// of its amplitude (a test): the slow prior is what keeps it out of the road's band.
    pub alignment_accel_sd_mps2: f64,
    /// Correlation time of the alignment's acceleration, s (default 10).
    pub alignment_time_s: f64,
    /// Fixed-lag smoother look-ahead, s (0 = filter only, strictly causal). Default 0.05: the
    /// filtered road is shrunk by the one-sample ambiguity between road and unsprung position
    /// (the tyre deflection is seen at once, the wheel's own motion only over the next samples);
    /// 10 samples resolve it, and the rest of a 0.5 s budget is better spent on the
    /// classifier's look-ahead.
    pub smoother_lag_s: f64,
    /// Lowest speed of the gain table, m/s; slower speeds use its gains (default 0.5).
    pub min_speed_mps: f64,
    /// Highest speed of the gain table, m/s (default 80).
    pub max_speed_mps: f64,
    /// Number of log-spaced speeds in the gain table (default 48).
    pub speed_grid_points: usize,
    /// Outputs stay invalid this long after the start and after a reset, s (default 0.2: the
    /// detail band converges within a few of its corner's time constants, 1/(2π · 0.25 c/m · v)
    /// = 0.08 s at 30 km/h; the long-wavelength common mode takes longer but the classifier
    /// does not use it).
    pub settle_s: f64,
    /// Normalised innovation squared (χ² with 3 degrees of freedom under the model) above which
    /// a sample counts toward divergence (default 1e6, i.e. a 1000σ innovation).
    pub divergence_nis: f64,
    /// Consecutive samples over `divergence_nis` that trigger a reset (default 20).
    pub divergence_samples: usize,
    /// Floors on the sensor noise the filter assumes, so that clean (noise-free) data or an
    /// identification that found no noise still gives a well-posed filter. Default 1e-5 m,
    /// 1e-3 m/s², 0.1 N (a tenth of a good sensor or less; with all three floors lower the
    /// covariance spans more than f64 resolves and the Riccati solution loses convergence).
    pub noise_floor: SensorNoise,
    /// Online adaptation of the sprung mass (see [`MassAdapter`](crate::observe::MassAdapter));
    /// the model's Φ, Γ, H and D follow the estimate, the gains stay those of the calibrated
    /// mass.
    pub mass_adaptation: MassAdaptSettings,
    /// Online re-identification of the wheel (m_us, k_t) from the drive itself (see
    /// [`WheelRefitObserver`](crate::observe::WheelRefitObserver)); a refit that moved them
    /// swaps in a design for the new wheel. Honoured where the methods build the observer
    /// ([`crate::methods::ObserverDesign::observer`], which the CLI and the services use); a
    /// bare [`KalmanObserver`] keeps its design.
    pub wheel_refit: WheelRefitSettings,
    /// The sensor offsets the filter estimates along with the road.
    pub sensor_offsets: SensorOffsetModel,
}

/// The sensor offsets that are states of the filter: how far from zero each may be when a
/// drive starts, and how far it may wander in a second (one standard deviation each).
///
/// Why states: the model's absolute height is pinned only by the long-wavelength road prior
/// (about a metre at class D), so an offset left in a channel is integrated into the car's and
/// the road's common level: on the team's urban drive a 5 mm deflection offset made the road's
/// error 840 times its height, a 0.1 m/s² accelerometer bias 36 times. As a state it is read
/// off the equations instead. Running means in front of the filter did remove constant
/// offsets, but their first estimates carry the ride's own motion (a mean of a few seconds of
/// wheel acceleration is the wheel's speed over that time), and the level floated with them:
/// 3 m at 10 s into the same drive. The filter starts with the offsets unknown (the `initial_*`
/// spreads) and runs its covariance sample by sample for `learn_s`, so large offsets are found
/// within seconds; from then on the steady-state gains track what the `drift_*` rates allow.
/// The load cell's offset is taken up by the deflection's; the body accelerometer's is read off
/// the stops (the `standstill_*` fields; see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorOffsetModel {
    /// The wheel accelerometer's offset at the start, m/s² (default 0.1: a bias and a tilt).
    pub initial_zdd_us_mps2: f64,
    /// The deflection sensor's offset at the start, m (default 0.05: a sensor's zero, a
    /// payload's sag).
    pub initial_z_def_m: f64,
    /// The wheel accelerometer's offset's wander, m/s² per √s (default 3e-4; 0 = constant).
    pub drift_zdd_us_mps2_per_sqrt_s: f64,
    /// The deflection sensor's offset's wander, m per √s (default 1e-4; 0 = constant).
    pub drift_z_def_m_per_sqrt_s: f64,
    /// How long after a start or a reset the filter runs its covariance sample by sample, s
    /// (default 10; 0 = steady-state gains from the first sample). A payload's sag is found
    /// within a second. Not until the covariance meets the steady state's: it never quite
    /// does, as the wheel accelerometer's offset is barely observable (it equals a tyre
    /// deflection of micrometres) and the steady state's covariance moves with the speed.
    pub learn_s: f64,
    /// Below this speed the car stands, m/s (default 0.02; 0 = the stops are not used). Where
    /// the car stands its body does not accelerate, so the body accelerometer's mean there is
    /// its bias: the one offset the equations leave to the road's level (see the module docs).
    /// A stop counts only where the wheel accelerometer's readings spread no more than 4 times
    /// the body's (variances; both read only their noise where the car stands, the road shakes
    /// the wheel far more while it rolls): a speed channel that reads zero while the car drives
    /// makes no stop, and such stops are counted
    /// ([`ObserverHealth::moving_stops`]) where they last `standstill_min_s` after settling.
    pub standstill_below_mps: f64,
    /// How long after the car stops its body is taken to have settled, s (default 2: the
    /// body mode's ring after braking, at ≥ 1 Hz and a damping ratio ≥ 0.2, is down to a tenth).
    pub standstill_settle_s: f64,
    /// Standing time, pooled over the stops (after each one's settling), before the body
    /// accelerometer's mean there is taken as its bias, s (default 2).
    pub standstill_min_s: f64,
    /// How far from zero that mean must be, in standard errors of a mean of white noise of the
    /// spread read, to be taken as the bias (default 6: three standard errors with only a
    /// quarter of the samples independent). A bias too small to pass changes the level by less
    /// than the noise of its estimate would.
    pub standstill_gate: f64,
}

impl Default for SensorOffsetModel {
    fn default() -> Self {
        SensorOffsetModel {
            initial_zdd_us_mps2: 0.1,
            initial_z_def_m: 0.05,
            drift_zdd_us_mps2_per_sqrt_s: 3e-4,
            drift_z_def_m_per_sqrt_s: 1e-4,
            learn_s: 10.0,
            standstill_below_mps: 0.02,
            standstill_settle_s: 2.0,
            standstill_min_s: 2.0,
            standstill_gate: 6.0,
        }
    }
}

impl SensorOffsetModel {
    /// No offsets: held at zero from the start, as the plain quarter car's channels.
    pub const NONE: SensorOffsetModel = SensorOffsetModel {
        initial_zdd_us_mps2: 0.0,
        initial_z_def_m: 0.0,
        drift_zdd_us_mps2_per_sqrt_s: 0.0,
        drift_z_def_m_per_sqrt_s: 0.0,
        learn_s: 0.0,
        standstill_below_mps: 0.0,
        standstill_settle_s: 2.0,
        standstill_min_s: 2.0,
        standstill_gate: 6.0,
    };

    /// The offset states with their (initial, drift) standard deviations.
    fn states(&self) -> [(usize, f64, f64); 2] {
        [
            (
                OFFSET_ZDD_US,
                self.initial_zdd_us_mps2,
                self.drift_zdd_us_mps2_per_sqrt_s,
            ),
            (
                OFFSET_Z_DEF,
                self.initial_z_def_m,
                self.drift_z_def_m_per_sqrt_s,
            ),
        ]
    }

    /// Checks every field, naming the first bad one.
    fn validate(&self) -> Result<()> {
        check_range(
            "sensor_offsets.initial_zdd_us_mps2",
            self.initial_zdd_us_mps2,
            0.0,
            100.0,
            "0 .. 100 m/s²",
        )?;
        check_range(
            "sensor_offsets.initial_z_def_m",
            self.initial_z_def_m,
            0.0,
            1.0,
            "0 .. 1 m",
        )?;
        check_range(
            "sensor_offsets.drift_zdd_us_mps2_per_sqrt_s",
            self.drift_zdd_us_mps2_per_sqrt_s,
            0.0,
            1.0,
            "0 .. 1 m/s² per √s",
        )?;
        check_range(
            "sensor_offsets.drift_z_def_m_per_sqrt_s",
            self.drift_z_def_m_per_sqrt_s,
            0.0,
            0.01,
            "0 .. 0.01 m per √s",
        )?;
        check_range(
            "sensor_offsets.learn_s",
            self.learn_s,
            0.0,
            600.0,
            "0 .. 600 s",
        )?;
        check_range(
            "sensor_offsets.standstill_below_mps",
            self.standstill_below_mps,
            0.0,
            1.4,
            "0 .. 1.4 m/s (walking pace)",
        )?;
        check_range(
            "sensor_offsets.standstill_settle_s",
            self.standstill_settle_s,
            0.0,
            60.0,
            "0 .. 60 s",
        )?;
        check_range(
            "sensor_offsets.standstill_min_s",
            self.standstill_min_s,
            0.1,
            600.0,
            "0.1 .. 600 s",
        )?;
        check_range(
            "sensor_offsets.standstill_gate",
            self.standstill_gate,
            0.0,
            1000.0,
            "0 .. 1000",
        )?;
        Ok(())
    }
}

impl Default for KalmanSettings {
    fn default() -> Self {
        KalmanSettings {
            prior_gd_n0_m3: 1024e-6,
            detail_gd_n0_m3: 262_144e-6,
            detail_from_cycles_per_m: 0.25,
            low_cut_cycles_per_m: DEFAULT_BAND_CYCLES_PER_M.0,
            alignment_accel_sd_mps2: 0.0,
            alignment_time_s: 10.0,
            smoother_lag_s: 0.05,
            min_speed_mps: 0.5,
            max_speed_mps: 80.0,
            speed_grid_points: 48,
            settle_s: 0.2,
            divergence_nis: 1e6,
            divergence_samples: 20,
            noise_floor: SensorNoise {
                pos_m: 1e-5,
                acc_mps2: 1e-3,
                force_n: 0.1,
            },
            mass_adaptation: MassAdaptSettings::default(),
            wheel_refit: WheelRefitSettings::default(),
            sensor_offsets: SensorOffsetModel::default(),
        }
    }
}

impl KalmanSettings {
    /// Checks every setting, naming the first bad one.
    pub fn validate(&self) -> Result<()> {
        check_range(
            "prior_gd_n0_m3",
            self.prior_gd_n0_m3,
            1e-9,
            10.0,
            "1e-9 .. 10 m³",
        )?;
        check_range(
            "detail_gd_n0_m3",
            self.detail_gd_n0_m3,
            1e-9,
            10.0,
            "1e-9 .. 10 m³",
        )?;
        check_range(
            "low_cut_cycles_per_m",
            self.low_cut_cycles_per_m,
            1e-4,
            1.0,
            "1e-4 .. 1 cycles/m",
        )?;
        check_range(
            "detail_from_cycles_per_m",
            self.detail_from_cycles_per_m,
            2.0 * self.low_cut_cycles_per_m,
            100.0,
            "2 × low_cut_cycles_per_m .. 100 cycles/m",
        )?;
        check_range(
            "alignment_accel_sd_mps2",
            self.alignment_accel_sd_mps2,
            0.0,
            10.0,
            "0 .. 10 m/s²",
        )?;
        check_range(
            "alignment_time_s",
            self.alignment_time_s,
            0.1,
            1000.0,
            "0.1 .. 1000 s",
        )?;
        check_range("smoother_lag_s", self.smoother_lag_s, 0.0, 2.0, "0 .. 2 s")?;
        check_range(
            "min_speed_mps",
            self.min_speed_mps,
            0.01,
            10.0,
            "0.01 .. 10 m/s",
        )?;
        check_range(
            "max_speed_mps",
            self.max_speed_mps,
            self.min_speed_mps * 1.01,
            1000.0,
            "> 1.01 × min_speed_mps, ≤ 1000 m/s",
        )?;
        check_range(
            "speed_grid_points",
            self.speed_grid_points as f64,
            2.0,
            1000.0,
            "2 .. 1000",
        )?;
        check_range("settle_s", self.settle_s, 0.0, 60.0, "0 .. 60 s")?;
        check_range("divergence_nis", self.divergence_nis, 10.0, 1e300, "≥ 10")?;
        check_range(
            "divergence_samples",
            self.divergence_samples as f64,
            1.0,
            1e9,
            "≥ 1",
        )?;
        check_range(
            "noise_floor.pos_m",
            self.noise_floor.pos_m,
            1e-12,
            1.0,
            "1e-12 .. 1 m",
        )?;
        check_range(
            "noise_floor.acc_mps2",
            self.noise_floor.acc_mps2,
            1e-9,
            100.0,
            "1e-9 .. 100 m/s²",
        )?;
        check_range(
            "noise_floor.force_n",
            self.noise_floor.force_n,
            1e-9,
            1e5,
            "1e-9 .. 1e5 N",
        )?;
        self.sensor_offsets.validate()?;
        self.mass_adaptation.validate()?;
        self.wheel_refit.validate()?;
        Ok(())
    }
}

/// The road prior of the model, at full scale or already scaled to the vehicle's roads.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoadPrior {
    /// Gd(n0) of the long-wavelength part, m³.
    pub prior_gd_n0_m3: f64,
    /// Gd(n0) of the detail part, m³.
    pub detail_gd_n0_m3: f64,
    /// Corner of the detail part's second-order high-pass, cycles/m.
    pub detail_from_cycles_per_m: f64,
    /// Low cut of the long-wavelength part, cycles/m.
    pub low_cut_cycles_per_m: f64,
    /// Standard deviation of the alignment's vertical acceleration, m/s² (0 = a level road).
    pub alignment_accel_sd_mps2: f64,
    /// Correlation time of the alignment's vertical acceleration, s.
    pub alignment_time_s: f64,
}

impl RoadPrior {
    /// The alignment acceleration's pole, rad/s.
    fn alignment_pole(&self) -> f64 {
        1.0 / self.alignment_time_s
    }

    /// The prior of `settings` for roads scaled by `scale` (Gd(n0) scales by s, frequencies by 1/s).
    pub fn from_settings(settings: &KalmanSettings, scale: f64) -> RoadPrior {
        RoadPrior {
            prior_gd_n0_m3: settings.prior_gd_n0_m3 * scale,
            detail_gd_n0_m3: settings.detail_gd_n0_m3 * scale,
            detail_from_cycles_per_m: settings.detail_from_cycles_per_m / scale,
            low_cut_cycles_per_m: settings.low_cut_cycles_per_m / scale,
            alignment_accel_sd_mps2: settings.alignment_accel_sd_mps2,
            alignment_time_s: settings.alignment_time_s,
        }
    }
}

/// The discrete quarter-car + road model at one speed.
#[derive(Debug, Clone, PartialEq)]
pub struct DiscreteModel {
    /// State transition Φ over one sample.
    pub phi: Mat5,
    /// First-order-hold input matrices: x_{k+1} = Φ x_k + Γ0 F_k + Γ1 F_{k+1}.
    pub gamma0: Vec5,
    /// See `gamma0`.
    pub gamma1: Vec5,
    /// Process noise covariance per sample (road noise exact, force noise through Γ0, Γ1).
    pub q: Mat5,
    /// Measurement matrix.
    pub h: Mat35,
    /// Feed-through of the force into the measurements.
    pub d: Vec3,
    /// Measurement noise covariance.
    pub r: Mat3,
}

/// Continuous-time matrices (A, B_F, H, D) of the quarter car with the road's long-wavelength
/// pole `alpha`, detail pole `beta` and alignment pole `gamma` (rad/s).
fn continuous(
    p: &QuarterCarParams,
    alpha: f64,
    beta: f64,
    gamma: f64,
) -> (Mat5, Vec5, Mat35, Vec3) {
    let (ms, mus, ks, kt) = (p.m_s_kg, p.m_us_kg, p.k_s_n_per_m, p.k_t_n_per_m);
    let mut a = Mat5::zeros();
    a[(0, 1)] = 1.0;
    a[(1, 0)] = -ks / ms;
    a[(1, 2)] = ks / ms;
    a[(2, 3)] = 1.0;
    a[(3, 0)] = ks / mus;
    a[(3, 2)] = -(ks + kt) / mus;
    a[(3, ROAD_LO)] = kt / mus;
    a[(3, ROAD_HI)] = kt / mus;
    a[(ROAD_LO, ROAD_LO)] = -alpha;
    // z_hi = s/(s+β)² · w: ż_hi = −2β z_hi − β² ∫z_hi + w.
    a[(ROAD_HI, ROAD_HI)] = -2.0 * beta;
    a[(ROAD_HI, ROAD_HI_INT)] = -beta * beta;
    a[(ROAD_HI_INT, ROAD_HI)] = 1.0;
    // Heights relative to the alignment: its acceleration is an inertial force on both masses.
    // The accelerometers read the absolute accelerations, which are the forces' alone (H).
    a[(1, ALIGNMENT_ACC)] = -1.0;
    a[(3, ALIGNMENT_ACC)] = -1.0;
    a[(ALIGNMENT_ACC, ALIGNMENT_ACC)] = -gamma;
    let mut b = Vec5::zeros();
    b[1] = -1.0 / ms;
    b[3] = 1.0 / mus;
    let mut h = Mat35::zeros();
    h[(0, 0)] = -ks / ms;
    h[(0, 2)] = ks / ms;
    h[(1, 0)] = ks / mus;
    h[(1, 2)] = -(ks + kt) / mus;
    h[(1, ROAD_LO)] = kt / mus;
    h[(1, ROAD_HI)] = kt / mus;
    h[(2, 0)] = 1.0;
    h[(2, 2)] = -1.0;
    h[(1, OFFSET_ZDD_US)] = 1.0;
    h[(2, OFFSET_Z_DEF)] = 1.0;
    let d = Vec3::new(-1.0 / ms, 1.0 / mus, 0.0);
    (a, b, h, d)
}

/// The three sensors' response at `f_hz` to a unit input that drives the car's four states
/// through `column` (row r) and reaches sensor r directly through `direct`: the first four
/// states' (jω − A)⁻¹ · column seen through H, plus the direct part (A, H of [`continuous`]).
/// `None` where the car's matrix is singular.
fn car_to_sensors(
    f_hz: f64,
    a: &Mat5,
    h: &Mat35,
    column: impl Fn(usize) -> f64,
    direct: impl Fn(usize) -> f64,
) -> Option<SVector<Complex, N_MEAS>> {
    let real = |x: f64| Complex::new(x, 0.0);
    let omega = std::f64::consts::TAU * f_hz;
    let a_car = SMatrix::<Complex, 4, 4>::from_fn(|r, c| real(a[(r, c)]));
    let input = SVector::<Complex, 4>::from_fn(|r, _| real(column(r)));
    let car = (SMatrix::<Complex, 4, 4>::identity() * Complex::new(0.0, omega) - a_car)
        .lu()
        .solve(&input)?;
    Some(SVector::<Complex, N_MEAS>::from_fn(|r, _| {
        (0..4).fold(real(direct(r)), |acc, c| acc + real(h[(r, c)]) * car[c])
    }))
}

/// First-order-hold discretisation of ẋ = A x + B F over `dt_s`: (Φ, Γ0, Γ1) with
/// x_{k+1} = Φ x_k + Γ0 F_k + Γ1 F_{k+1}.
fn hold_discretisation(a: &Mat5, b: &Vec5, dt_s: f64) -> (Mat5, Vec5, Vec5) {
    let n = N_STATES;
    // exp([[A dt, B dt, 0], [0, 0, 1], [0, 0, 0]]).
    let mut m = DMatrix::<f64>::zeros(n + 2, n + 2);
    for i in 0..n {
        for j in 0..n {
            m[(i, j)] = a[(i, j)] * dt_s;
        }
        m[(i, n)] = b[i] * dt_s;
    }
    m[(n, n + 1)] = 1.0;
    let e = expm(&m);
    let mut phi = Mat5::zeros();
    let mut g1p = Vec5::zeros();
    let mut g2p = Vec5::zeros();
    for i in 0..n {
        for j in 0..n {
            phi[(i, j)] = e[(i, j)];
        }
        g1p[i] = e[(i, n)];
        g2p[i] = e[(i, n + 1)];
    }
    // x_{k+1} = Φ x_k + Γ1' F_k + Γ2' (F_{k+1} − F_k).
    (phi, g1p - g2p, g2p)
}

/// Transition matrix and force inputs of the model with sprung mass `m_s_kg` at `v_mps`: what a
/// sprung-mass change alters (Q, R and the gains stay those of the design).
fn transition_at_mass(
    p: &QuarterCarParams,
    road: &RoadPrior,
    m_s_kg: f64,
    v_mps: f64,
    dt_s: f64,
) -> (Mat5, Vec5, Vec5) {
    let tau = std::f64::consts::TAU;
    let alpha = tau * road.low_cut_cycles_per_m * v_mps;
    let beta = tau * road.detail_from_cycles_per_m * v_mps;
    let q = QuarterCarParams {
        m_s_kg,
        ..p.clone()
    };
    let (a, b, _, _) = continuous(&q, alpha, beta, road.alignment_pole());
    hold_discretisation(&a, &b, dt_s)
}

impl DiscreteModel {
    /// Discretises the quarter car + ISO road model at `v_mps`, sample period `dt_s`.
    ///
    /// `road` describes the road prior (see the module docs); `noise` the sensors (already
    /// floored by the caller); `offsets` how fast their offsets wander.
    pub fn new(
        p: &QuarterCarParams,
        noise: &SensorNoise,
        offsets: &SensorOffsetModel,
        road: &RoadPrior,
        v_mps: f64,
        dt_s: f64,
    ) -> DiscreteModel {
        let tau = std::f64::consts::TAU;
        let alpha = tau * road.low_cut_cycles_per_m * v_mps;
        let beta = tau * road.detail_from_cycles_per_m * v_mps;
        // One-sided temporal PSD Gd n0² v / f² of integrated white noise of intensity q: q/(2π² f²).
        let q_of =
            |gd: f64| 2.0 * std::f64::consts::PI.powi(2) * N0_CYCLES_PER_M.powi(2) * gd * v_mps;
        let (a, b, h, d) = continuous(p, alpha, beta, road.alignment_pole());
        let n = N_STATES;
        let (phi, gamma0, gamma1) = hold_discretisation(&a, &b, dt_s);

        // Van Loan: exp([[−A, G Qc Gᵀ], [0, Aᵀ]] dt) = [[·, Φ⁻¹ Qd], [0, Φᵀ]].
        let mut vl = DMatrix::<f64>::zeros(2 * n, 2 * n);
        for i in 0..n {
            for j in 0..n {
                vl[(i, j)] = -a[(i, j)] * dt_s;
                vl[(n + i, n + j)] = a[(j, i)] * dt_s;
            }
        }
        vl[(ROAD_LO, n + ROAD_LO)] = q_of(road.prior_gd_n0_m3) * dt_s;
        vl[(ROAD_HI, n + ROAD_HI)] = q_of(road.detail_gd_n0_m3) * dt_s;
        // First-order Gauss–Markov: intensity 2γσ² keeps its variance at σ².
        vl[(ALIGNMENT_ACC, n + ALIGNMENT_ACC)] =
            2.0 * road.alignment_pole() * road.alignment_accel_sd_mps2.powi(2) * dt_s;
        for (state, _, drift) in offsets.states() {
            vl[(state, n + state)] = drift * drift * dt_s;
        }
        let ev = expm(&vl);
        let mut e12 = Mat5::zeros();
        for i in 0..n {
            for j in 0..n {
                e12[(i, j)] = ev[(i, n + j)];
            }
        }
        let mut q = phi * e12;
        let sf2 = noise.force_n * noise.force_n;
        q += (gamma0 * gamma0.transpose() + gamma1 * gamma1.transpose()) * sf2;
        q = (q + q.transpose()) * 0.5;

        let mut r = Mat3::zeros();
        r[(0, 0)] = noise.acc_mps2 * noise.acc_mps2;
        r[(1, 1)] = noise.acc_mps2 * noise.acc_mps2;
        r[(2, 2)] = noise.pos_m * noise.pos_m;
        r += d * d.transpose() * sf2;
        DiscreteModel {
            phi,
            gamma0,
            gamma1,
            q,
            h,
            d,
            r,
        }
    }
}

/// Stabilising solution P (prior covariance) of the filter DARE
/// P = Φ P Φᵀ − Φ P Hᵀ (H P Hᵀ + R)⁻¹ H P Φᵀ + Q, by the structure-preserving doubling
/// algorithm (each iteration doubles the horizon of the Riccati difference equation started at
/// P = 0). Where rounding keeps the doubling from settling (a covariance spanning many decades,
/// as with very quiet sensors at high speed), the Riccati difference equation is iterated from
/// its best iterate instead. Returns `None` if neither converges.
pub fn solve_filter_dare(phi: &Mat5, h: &Mat35, q: &Mat5, r: &Mat3) -> Option<Mat5> {
    let r_inv = r.try_inverse()?;
    // Dual of the control DARE: A0 = Φᵀ, G0 = Hᵀ R⁻¹ H, H0 = Q.
    let mut ak = phi.transpose();
    let mut gk = h.transpose() * r_inv * h;
    let mut hk = *q;
    let eye = Mat5::identity();
    let mut best = (f64::INFINITY, hk);
    for _ in 0..64 {
        let Some(w) = (eye + gk * hk).try_inverse() else {
            break;
        };
        let a_next = ak * w * ak;
        let g_next = gk + ak * w * gk * ak.transpose();
        let h_next = hk + ak.transpose() * hk * w * ak;
        let change = (h_next - hk).norm() / h_next.norm().max(f64::MIN_POSITIVE);
        ak = a_next;
        gk = (g_next + g_next.transpose()) * 0.5;
        hk = (h_next + h_next.transpose()) * 0.5;
        if !hk.iter().all(|x| x.is_finite()) {
            break;
        }
        if change < best.0 {
            best = (change, hk);
        }
        if change <= 1e-14 {
            return Some(hk);
        }
    }
    // Rounding can keep the doubling's relative change above 1e-14 on stiff models (high sample
    // rates, slow road modes, quiet sensors). Its best iterate is then refined by the Riccati
    // difference equation: briefly when it already satisfies the equation to 1e-4, at length
    // otherwise; the result must satisfy the equation to 1e-5 (the steady-state gain is then
    // within ~1e-5 of the optimum, far below what the model's own accuracy allows).
    let good_start = dare_residual(phi, h, q, r, &best.1).is_some_and(|res| res <= 1e-4);
    let steps = if good_start { 20_000 } else { 200_000 };
    let p = riccati_iterate(phi, h, q, r, &best.1, steps)?;
    let residual = dare_residual(phi, h, q, r, &p)?;
    (residual <= 1e-5).then_some(p)
}

/// Relative residual ‖Φ(P − PHᵀ(HPHᵀ + R)⁻¹HP)Φᵀ + Q − P‖ / ‖P‖ of the filter DARE.
fn dare_residual(phi: &Mat5, h: &Mat35, q: &Mat5, r: &Mat3, p: &Mat5) -> Option<f64> {
    let s_inv = (h * p * h.transpose() + r).try_inverse()?;
    let next = phi * (p - p * h.transpose() * s_inv * h * p) * phi.transpose() + q;
    let res = (next - p).norm() / p.norm().max(f64::MIN_POSITIVE);
    res.is_finite().then_some(res)
}

/// The Riccati difference equation iterated from `p0` until it stops changing or `max_steps`
/// have run; `None` if it blows up.
fn riccati_iterate(
    phi: &Mat5,
    h: &Mat35,
    q: &Mat5,
    r: &Mat3,
    p0: &Mat5,
    max_steps: usize,
) -> Option<Mat5> {
    let mut p = *p0;
    for _ in 0..max_steps {
        let s_inv = (h * p * h.transpose() + r).try_inverse()?;
        let k = p * h.transpose() * s_inv;
        let next = phi * ((Mat5::identity() - k * h) * p) * phi.transpose() + q;
        let next = (next + next.transpose()) * 0.5;
        if !next.iter().all(|x| x.is_finite()) {
            return None;
        }
        let change = (next - p).norm() / next.norm().max(f64::MIN_POSITIVE);
        p = next;
        if change <= 1e-13 {
            break;
        }
    }
    Some(p)
}

/// Steady-state quantities of the filter at one grid speed.
#[derive(Debug, Clone)]
struct GridPoint {
    phi: Mat5,
    /// Process noise per sample (for the covariance while the filter starts).
    q: Mat5,
    /// Steady-state prior covariance P.
    p: Mat5,
    /// Measurement-update gain K = P Hᵀ S⁻¹.
    k: Mat53,
    /// Inverse innovation covariance S⁻¹ (for the NIS test).
    s_inv: Mat3,
}

/// The Kalman observer's design for one vehicle, its settings and sample rate: steady-state
/// gains and smoother gains over the speed grid, the sprung-mass tables, the health thresholds.
///
/// Immutable once built: [`KalmanDesign::new`] solves the Riccati equation at every grid speed
/// (the costly part), and any number of corners share the result through an `Arc`
/// ([`KalmanObserver::from_design`]), each with its own state.
#[derive(Debug, Clone)]
pub struct KalmanDesign {
    /// The speeds of `points`.
    speeds: LogGrid,
    points: Vec<GridPoint>,
    /// Road rows of the smoother gains, `points.len() × (lag + 1)`: g_i = e_rᵀ Σ⁽ⁱ⁾ Hᵀ S⁻¹.
    smoother: Vec<[f64; N_MEAS]>,
    lag: usize,
    gamma0: Vec5,
    gamma1: Vec5,
    h: Mat35,
    d: Vec3,
    /// Measurement noise covariance (for the covariance while the filter starts).
    r: Mat3,
    /// Φ, Γ over the sprung mass, when it is adapted.
    mass: Option<MassTable>,
    /// Outputs stay invalid this many samples after the start and after a reset.
    settle_samples: usize,
    /// The covariance runs sample by sample this many samples after the start and a reset.
    learn_samples: usize,
    divergence_nis: f64,
    divergence_samples: usize,
    /// The calibrated car (k_s for the mass-dependent rows).
    quarter_car: QuarterCarParams,
    /// Sample rate, Hz.
    sample_rate_hz: f64,
    /// The model at the calibrated sprung mass, where every corner starts.
    calibrated: MassCell,
    /// The sprung-mass adaptation at its start (None when adaptation is off); every corner
    /// runs a copy of it.
    adapter: Option<MassAdapter>,
    /// The vehicle and settings designed for, so that a refit wheel can be designed alike.
    vehicle: VehicleConfig,
    settings: KalmanSettings,
}

/// Transition matrices tabulated over μ = 1/m_s between the adaptation's bounds. The model's A
/// is linear in μ, so Φ(μ) is smooth and linear interpolation between close points is accurate
/// (measured in the tests); H and D are exactly linear in μ and computed directly.
#[derive(Debug, Clone)]
struct MassTable {
    mu0: f64,
    dmu: f64,
    n: usize,
    /// Φ at grid speed i and μ point j: `phi[i * n + j]`.
    phi: Vec<Mat5>,
    /// Γ0 and Γ1 at μ point j (they do not depend on the speed: the force drives the car's
    /// states only, and those do not feel the road poles).
    gamma: Vec<(Vec5, Vec5)>,
}

impl MassTable {
    /// μ point index and weight of the upper neighbour for μ = 1/m_s.
    fn locate_mu(&self, mu: f64) -> (usize, f64) {
        let last = self.n - 1;
        let u = ((mu - self.mu0) / self.dmu).clamp(0.0, last as f64);
        let j = (u.floor() as usize).min(last.saturating_sub(1));
        (j, (u - j as f64).clamp(0.0, 1.0))
    }
}

/// The model's parts that follow the sprung mass, at one value of it.
#[derive(Debug, Clone, Copy, Default)]
struct MassCell {
    m_s_kg: f64,
    /// μ point index and upper weight in the [`MassTable`].
    j: usize,
    u: f64,
    gamma0: Vec5,
    gamma1: Vec5,
    h: Mat35,
    d: Vec3,
}

impl KalmanDesign {
    /// Grid index and weight of the upper neighbour for speed `v`.
    fn locate(&self, v: f64) -> (usize, f64) {
        self.speeds.locate(v)
    }
}

/// The state coordinates the Riccati equation is solved in, x' = T x, and T⁻¹: the suspension
/// deflection z_s − z_us and the tyre deflection z_us − (z_lo + z_hi) in place of the body and
/// wheel heights (the velocities and road states stay).
///
/// Why: the car's absolute height is pinned only by the long-wavelength road prior, so P holds
/// it as a common part of about 1e-3 m² in z_s, z_us and z_lo alike, while the sensors know the
/// deflections to 1e-10 m² or better. In absolute heights the deflections' covariance is the
/// difference of nearly equal large entries, and at high sample rates the doubling's rounding
/// (relative 1e-16 of the large part) swamps it: the doubling stalled, and the Riccati iteration
/// it fell back on took ≈ 0.5 s at 1 kHz and could still end indefinite, with a closed loop
/// growing at some speeds. In deflections every entry has its own scale and the doubling
/// settles in about 20 steps at every rate. T is made of ±1 and 0, so the change is exact.
fn relative_coordinates() -> (Mat5, Mat5) {
    let mut t = Mat5::identity();
    t[(0, 2)] = -1.0;
    t[(2, ROAD_LO)] = -1.0;
    t[(2, ROAD_HI)] = -1.0;
    // z_us = x'2 + z_lo + z_hi, z_s = x'0 + z_us.
    let mut t_inv = Mat5::identity();
    t_inv[(2, ROAD_LO)] = 1.0;
    t_inv[(2, ROAD_HI)] = 1.0;
    t_inv[(0, 2)] = 1.0;
    t_inv[(0, ROAD_LO)] = 1.0;
    t_inv[(0, ROAD_HI)] = 1.0;
    (t, t_inv)
}

/// Steady-state gain, prior covariance and innovation covariance of one discrete model (the
/// Riccati equation solved in [`relative_coordinates`]).
fn steady_state(model: &DiscreteModel) -> Result<(Mat5, Mat53, Mat3)> {
    let (t, t_inv) = relative_coordinates();
    let p_relative = solve_filter_dare(
        &(t * model.phi * t_inv),
        &(model.h * t_inv),
        &(t * model.q * t.transpose()),
        &model.r,
    )
    .ok_or_else(|| EstimatorError::Numerical("Kalman DARE did not converge".into()))?;
    let p = t_inv * p_relative * t_inv.transpose();
    gains(model, (p + p.transpose()) * 0.5)
}

/// The gain and innovation covariance that follow from the prior covariance `p` (the Riccati
/// solution) of `model`.
fn gains(model: &DiscreteModel, p: Mat5) -> Result<(Mat5, Mat53, Mat3)> {
    let s = model.h * p * model.h.transpose() + model.r;
    let s_inv = s
        .try_inverse()
        .ok_or_else(|| EstimatorError::Numerical("singular innovation covariance".into()))?;
    let k = p * model.h.transpose() * s_inv;
    Ok((p, k, s_inv))
}

/// Riccati solutions kept from one design to the next, outside the estimator (which does no
/// I/O): a service hands [`KalmanDesign::with_store`] one that keeps them in files, so that a
/// restart reads what it would otherwise solve again (since the Riccati equation is solved in
/// deflection coordinates, about a millisecond at 1 kHz either way; the store stays for designs
/// whose solve is slow, and it costs one small file).
///
/// The key is a hash of everything the solutions depend on (every grid model's Φ, H, Q and R to
/// the bit, and the solver's version), so a changed vehicle, rate, noise or setting misses.
pub trait SolutionStore {
    /// The values kept under `key`, when there are exactly `len` of them.
    fn load(&self, key: u64, len: usize) -> Option<Vec<f64>>;
    /// Keeps `values` under `key` (best effort: a store that cannot write reports it itself).
    fn save(&self, key: u64, values: &[f64]);
}

/// Bumped whenever [`solve_filter_dare`] changes what it returns, so stored solutions of an
/// older solver are not used.
const SOLVER_VERSION: &[u8] = b"roadprof kalman riccati v2 relative coordinates";

/// FNV-1a over the solver version and the grid models' Φ, H, Q, R bits.
fn solutions_key(models: &[DiscreteModel]) -> u64 {
    let mut hash = Fnv1a::default();
    hash.eat(SOLVER_VERSION);
    hash.eat(&(models.len() as u64).to_le_bytes());
    for m in models {
        let parts = [
            m.phi.as_slice(),
            m.h.as_slice(),
            m.q.as_slice(),
            m.r.as_slice(),
        ];
        for v in parts.into_iter().flatten() {
            hash.eat(&v.to_bits().to_le_bytes());
        }
    }
    hash.finish()
}

/// Prior covariance, gain and innovation covariance at every grid model: read from `store`
/// when it holds them (finite, the right count), else solved on the machine's cores and saved.
fn grid_solutions(
    models: &[DiscreteModel],
    store: Option<&dyn SolutionStore>,
) -> Result<Vec<(Mat5, Mat53, Mat3)>> {
    const PER_MODEL: usize = N_STATES * N_STATES;
    let key = solutions_key(models);
    let stored = store
        .and_then(|s| s.load(key, models.len() * PER_MODEL))
        .filter(|v| v.len() == models.len() * PER_MODEL && v.iter().all(|x| x.is_finite()));
    if let Some(values) = stored {
        return models
            .iter()
            .zip(values.chunks_exact(PER_MODEL))
            .map(|(m, p)| gains(m, Mat5::from_column_slice(p)))
            .collect();
    }
    // The Riccati solutions are independent per speed (≈ 30 µs each at 1 kHz, more where the
    // doubling falls back on the iteration): solved on the machine's cores, each result kept at
    // its speed's index, so the design is the same whatever the number of threads.
    let solved: Vec<(Mat5, Mat53, Mat3)> = solve_grid(models.len(), |i| steady_state(&models[i]))
        .into_iter()
        .collect::<Result<_>>()?;
    if let Some(store) = store {
        let values: Vec<f64> = solved
            .iter()
            .flat_map(|(p, _, _)| p.iter().copied())
            .collect();
        store.save(key, &values);
    }
    Ok(solved)
}

/// `f(0) .. f(n − 1)` in index order, computed on up to the machine's available cores (each
/// thread takes the next index not yet taken, so uneven costs spread out).
fn solve_grid<T: Send>(n: usize, f: impl Fn(usize) -> T + Sync) -> Vec<T> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    let threads = std::thread::available_parallelism()
        .map_or(1, |t| t.get())
        .min(n);
    if threads <= 1 {
        return (0..n).map(f).collect();
    }
    let next = AtomicUsize::new(0);
    let work = || {
        let mut done = Vec::new();
        loop {
            let i = next.fetch_add(1, Ordering::Relaxed);
            if i >= n {
                return done;
            }
            done.push((i, f(i)));
        }
    };
    let mut all: Vec<(usize, T)> = std::thread::scope(|scope| {
        let helpers: Vec<_> = (1..threads).map(|_| scope.spawn(work)).collect();
        let mut all = work();
        for h in helpers {
            match h.join() {
                Ok(done) => all.extend(done),
                Err(panic) => std::panic::resume_unwind(panic),
            }
        }
        all
    });
    all.sort_unstable_by_key(|(i, _)| *i);
    all.into_iter().map(|(_, t)| t).collect()
}

/// The Kalman road observer of one corner (implements [`RoadObserver`]): a shared
/// [`KalmanDesign`] and this corner's state.
#[derive(Clone)]
pub struct KalmanObserver {
    design: Arc<KalmanDesign>,
    // --- this corner's state ---
    x_post: Vec5,
    f_prev: f64,
    v_prev: f64,
    /// The time stamps' gaps (samples missing before each sample).
    gaps: GapWatch,
    /// Where the covariance is after the start or the last reset.
    start: StartPhase,
    /// The last sample's a-posteriori covariance while `start` is running.
    start_p: Mat5,
    started: bool,
    /// Samples since the start or last reset.
    since_reset: usize,
    over_nis: usize,
    last_nis: f64,
    /// Samples processed.
    k: u64,
    /// `k` modulo lag + 1: this sample's slot in the rings (kept, not divided out per sample).
    slot: usize,
    health: ObserverHealth,
    // Smoother ring buffers, length lag + 1, indexed by sample number modulo lag + 1.
    ring_prior_road: Vec<f64>,
    /// Innovations, twice over (slot i and i + lag + 1 hold the same one), so that a
    /// sample's look-ahead is one contiguous run whatever its slot.
    ring_nu: Vec<[f64; N_MEAS]>,
    /// Speed-grid index and weight of each sample's speed (located once, by its step).
    ring_loc: Vec<(usize, f64)>,
    ring_valid: Vec<bool>,
    /// The last speed located and where: speeds often repeat (a CAN speed updates more slowly
    /// than the suspension is sampled), and locating one takes a logarithm.
    last_loc: (f64, usize, f64),
    /// Online sprung-mass estimator (None when adaptation is off).
    adapter: Option<MassAdapter>,
    /// The model at the current sprung mass.
    cell: MassCell,
    /// Φ at the cell's sprung mass for grid speeds `i` and `i + 1`, keyed by (i, the cell's μ
    /// point and weight): the prediction then blends two matrices by speed, not four.
    phi_pair: Option<((usize, usize, u64), [Mat5; 2])>,
    /// The body accelerometer's bias, read off the stops.
    standstill: StandstillBias,
}

/// The body accelerometer's bias, read where the car stands (see
/// [`SensorOffsetModel::standstill_below_mps`]): the mean of the channel over the stops so far,
/// each from its settling on, once it is far enough from zero to tell.
#[derive(Debug, Clone, Copy, PartialEq)]
struct StandstillBias {
    /// Speed below which the car stands, m/s (0 = off).
    below_mps: f64,
    /// Samples of each stop left out while the body settles.
    settle_samples: usize,
    /// Samples (pooled) before a bias is taken.
    min_samples: usize,
    /// Standard errors the mean must be from zero.
    gate: f64,
    /// Samples of the current stop so far.
    run: usize,
    /// Body accelerations read at the current stop (after its settling).
    stop: Sums,
    /// Wheel accelerations read at the current stop, for the test that the car stands.
    stop_wheel: Sums,
    /// Body accelerations over the stops before it at which the car stood.
    pooled: Sums,
    /// Stops of at least `min_samples` after settling left out because the car moved there
    /// (the speed read zero while it drove).
    moving_stops: u64,
    /// The bias taken off the channel, m/s².
    bias: f64,
}

/// Sum, sum of squares and count of accelerations.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Sums {
    sum: f64,
    sum_sq: f64,
    count: usize,
}

impl Sums {
    fn add(&mut self, x: f64) {
        self.sum += x;
        self.sum_sq += x * x;
        self.count += 1;
    }

    fn plus(&self, other: &Sums) -> Sums {
        Sums {
            sum: self.sum + other.sum,
            sum_sq: self.sum_sq + other.sum_sq,
            count: self.count + other.count,
        }
    }

    /// Mean and variance (about the mean), for at least two values.
    fn mean_var(&self) -> Option<(f64, f64)> {
        (self.count >= 2).then(|| {
            let n = self.count as f64;
            let mean = self.sum / n;
            (mean, (self.sum_sq / n - mean * mean).max(0.0))
        })
    }
}

/// A stop counts only while the wheel accelerometer's readings there spread at most this many
/// times the body accelerometer's (variances). Standing, both read their noise alone: the
/// ratio is 0.9 on the project's and on the team's urban drives. Rolling, the road shakes the
/// wheel far more than the suspension lets through to the body: over 6 s windows of those
/// drives the ratio is 18 at the least, 31 at the tenth percentile. The mean of the body's
/// motion over a few seconds is no bias: with the speed channel reading zero over 8 s of the
/// urban drive, it took 0.0057 m/s² into the bias of the next real stop. The test needs no
/// noise level (a preset states none) and passes a wheel accelerometer up to twice as noisy.
const STILL_WHEEL_TO_BODY: f64 = 4.0;

impl StandstillBias {
    fn new(model: &SensorOffsetModel, sample_rate_hz: f64) -> StandstillBias {
        let samples = |s: f64| (s * sample_rate_hz).round() as usize;
        StandstillBias {
            below_mps: model.standstill_below_mps,
            settle_samples: samples(model.standstill_settle_s),
            min_samples: samples(model.standstill_min_s).max(2),
            gate: model.standstill_gate,
            run: 0,
            stop: Sums::default(),
            stop_wheel: Sums::default(),
            pooled: Sums::default(),
            moving_stops: 0,
            bias: 0.0,
        }
    }

    /// True while the current stop's readings are those of a car standing.
    fn standing(&self) -> bool {
        match (self.stop.mean_var(), self.stop_wheel.mean_var()) {
            (Some((_, body)), Some((_, wheel))) => wheel <= STILL_WHEEL_TO_BODY * body,
            _ => false,
        }
    }

    /// Takes in one complete sample at speed `v_mps` (finite) reading `zdd_s_mps2` on the body
    /// and `zdd_us_mps2` on the wheel.
    fn observe(&mut self, v_mps: f64, zdd_s_mps2: f64, zdd_us_mps2: f64) {
        // A saturated or broken reading is no part of a mean: one would hold the bias for good.
        let sane = |a: f64| a.abs() < super::MAX_SANE_ACCELERATION_MPS2;
        if !(sane(zdd_s_mps2) && sane(zdd_us_mps2)) {
            return;
        }
        if v_mps >= self.below_mps {
            if self.stop.count > 0 {
                if self.standing() {
                    self.pooled = self.pooled.plus(&self.stop);
                } else if self.stop.count >= self.min_samples {
                    // Counted only where the stop was long enough to tell: a few samples' spreads
                    // would report a sound speed sensor.
                    self.moving_stops += 1;
                }
                self.stop = Sums::default();
                self.stop_wheel = Sums::default();
            }
            self.run = 0;
            return;
        }
        self.run += 1;
        if self.run <= self.settle_samples {
            return;
        }
        self.stop.add(zdd_s_mps2);
        self.stop_wheel.add(zdd_us_mps2);
        let all = if self.standing() {
            self.pooled.plus(&self.stop)
        } else {
            self.pooled
        };
        self.bias = match all.mean_var() {
            Some((mean, var)) if all.count >= self.min_samples => {
                let std_err = (var / all.count as f64).sqrt();
                if mean.abs() > self.gate * std_err {
                    mean
                } else {
                    0.0
                }
            }
            _ => 0.0,
        };
    }
}

/// Where the filter's covariance is after a start or a reset. The steady-state gains are those
/// of a filter that has run for long; started with the offsets unknown it is far from that, and
/// its gains are then the Riccati difference equation's, sample by sample, for the first
/// [`SensorOffsetModel::learn_s`].
#[derive(Debug, Clone, Copy, PartialEq)]
enum StartPhase {
    /// The next sample starts the covariance from the steady one with the offsets unknown.
    Pending,
    /// The last sample's a-posteriori covariance is in `start_p`.
    Running,
    /// The steady-state gains apply.
    Settled,
}

/// The sprung mass reaches the model only when the adapter's estimate has moved this far
/// (relative) from the one in use: it moves a little every sample, and each move means new Φ
/// blends. A tenth of a percent is a tenth of what the adaptation resolves (its unbiasedness is
/// tested to 2 %).
const MASS_APPLY_TOLERANCE: f64 = 1e-3;

/// The model's mass-dependent parts at `m_s_kg`: Γ interpolated in the table (exact without
/// one), H and D exactly (rows of the body acceleration, linear in 1/m_s).
fn mass_cell(design: &KalmanDesign, m_s_kg: f64) -> MassCell {
    let mut cell = MassCell {
        h: design.h,
        d: design.d,
        ..MassCell::default()
    };
    cell.set_mass(design, m_s_kg);
    cell
}

impl MassCell {
    /// Moves the cell to `m_s_kg` in place (every sample while the mass adapts): only the parts
    /// that follow the mass are written, the rest of H and D stays the design's.
    fn set_mass(&mut self, design: &KalmanDesign, m_s_kg: f64) {
        let mu = 1.0 / m_s_kg;
        match &design.mass {
            Some(t) => {
                let (j, u) = t.locate_mu(mu);
                let (a, b) = (&t.gamma[j], &t.gamma[j + 1]);
                (self.j, self.u) = (j, u);
                self.gamma0 = a.0 * (1.0 - u) + b.0 * u;
                self.gamma1 = a.1 * (1.0 - u) + b.1 * u;
            }
            None => {
                (self.j, self.u) = (0, 0.0);
                (self.gamma0, self.gamma1) = (design.gamma0, design.gamma1);
            }
        }
        let ks_per_m = design.quarter_car.k_s_n_per_m / m_s_kg;
        self.m_s_kg = m_s_kg;
        self.h[(0, 0)] = -ks_per_m;
        self.h[(0, 2)] = ks_per_m;
        self.d[0] = -mu;
    }
}

/// The sensor noise the filter is designed for: the vehicle's, raised to the settings' floor.
fn assumed_noise(vehicle: &VehicleConfig, settings: &KalmanSettings) -> SensorNoise {
    let floor = settings.noise_floor;
    SensorNoise {
        pos_m: vehicle.noise.pos_m.max(floor.pos_m),
        acc_mps2: vehicle.noise.acc_mps2.max(floor.acc_mps2),
        force_n: vehicle.noise.force_n.max(floor.force_n),
    }
}

impl KalmanDesign {
    /// Designs the observer for `vehicle` (its quarter-car parameters, sensor noise, sample rate
    /// and road scale): solves the Riccati equation on the speed grid.
    pub fn new(vehicle: &VehicleConfig, settings: &KalmanSettings) -> Result<Self> {
        KalmanDesign::with_store(vehicle, settings, None)
    }

    /// [`KalmanDesign::new`], with the Riccati solutions read from `store` when it holds them
    /// for exactly these models and saved to it when solved: the design is the same to the bit
    /// either way.
    pub fn with_store(
        vehicle: &VehicleConfig,
        settings: &KalmanSettings,
        store: Option<&dyn SolutionStore>,
    ) -> Result<Self> {
        vehicle.validate()?;
        settings.validate()?;
        let dt = 1.0 / vehicle.sample_rate_hz;
        let noise = assumed_noise(vehicle, settings);
        // A road scaled by s in height and length has Gd'(n0) = s·Gd(n0) at the same n0 (w = 2).
        let road = RoadPrior::from_settings(settings, vehicle.road_scale);
        let lag = (settings.smoother_lag_s * vehicle.sample_rate_hz).round() as usize;
        let n_grid = settings.speed_grid_points;
        let speeds = LogGrid::new(settings.min_speed_mps, settings.max_speed_mps, n_grid);
        let mut points = Vec::with_capacity(n_grid);
        let mut smoother = Vec::with_capacity(n_grid * (lag + 1));
        let models: Vec<DiscreteModel> = (0..n_grid)
            .map(|i| {
                let v = speeds.point(i);
                DiscreteModel::new(
                    &vehicle.quarter_car,
                    &noise,
                    &settings.sensor_offsets,
                    &road,
                    v,
                    dt,
                )
            })
            .collect();
        let solved = grid_solutions(&models, store)?;
        let mut first: Option<DiscreteModel> = None;
        for (model, (p, k, s_inv)) in models.into_iter().zip(solved) {
            // Σ⁽⁰⁾ = P, Σ⁽ⁱ⁺¹⁾ = Σ⁽ⁱ⁾ [Φ (I − K H)]ᵀ; only the road row matters.
            let closed_t = (model.phi * (Mat5::identity() - k * model.h)).transpose();
            let ht_sinv = model.h.transpose() * s_inv;
            let mut sigma_row = p.row(ROAD_LO) + p.row(ROAD_HI);
            for _ in 0..=lag {
                let g = sigma_row * ht_sinv;
                smoother.push([g[0], g[1], g[2]]);
                sigma_row *= closed_t;
            }
            points.push(GridPoint {
                phi: model.phi,
                q: model.q,
                p,
                k,
                s_inv,
            });
            if first.is_none() {
                first = Some(model);
            }
        }
        let first = first.ok_or_else(|| EstimatorError::NotEnoughData("empty grid".into()))?;
        let ma = &settings.mass_adaptation;
        let (mass, adapter) = if ma.enabled {
            let p = &vehicle.quarter_car;
            let mu0 = 1.0 / (ma.max_ratio * p.m_s_kg);
            let mu1 = 1.0 / (ma.min_ratio * p.m_s_kg);
            let n = ma.grid_points;
            let dmu = (mu1 - mu0) / (n - 1) as f64;
            let mut phi = Vec::with_capacity(n_grid * n);
            for i in 0..n_grid {
                let v = speeds.point(i);
                for j in 0..n {
                    let m = 1.0 / (mu0 + dmu * j as f64);
                    phi.push(transition_at_mass(p, &road, m, v, dt).0);
                }
            }
            let gamma = (0..n)
                .map(|j| {
                    let m = 1.0 / (mu0 + dmu * j as f64);
                    let (_, g0, g1) = transition_at_mass(p, &road, m, settings.min_speed_mps, dt);
                    (g0, g1)
                })
                .collect();
            let table = MassTable {
                mu0,
                dmu,
                n,
                phi,
                gamma,
            };
            let adapter = MassAdapter::new(ma, p, &noise, vehicle.sample_rate_hz)?;
            (Some(table), Some(adapter))
        } else {
            (None, None)
        };
        let mut design = KalmanDesign {
            speeds,
            points,
            smoother,
            lag,
            gamma0: first.gamma0,
            gamma1: first.gamma1,
            h: first.h,
            d: first.d,
            r: first.r,
            mass,
            settle_samples: (settings.settle_s * vehicle.sample_rate_hz).round() as usize,
            learn_samples: (settings.sensor_offsets.learn_s * vehicle.sample_rate_hz).round()
                as usize,
            divergence_nis: settings.divergence_nis,
            divergence_samples: settings.divergence_samples,
            quarter_car: vehicle.quarter_car.clone(),
            sample_rate_hz: vehicle.sample_rate_hz,
            calibrated: MassCell::default(),
            adapter,
            vehicle: vehicle.clone(),
            settings: settings.clone(),
        };
        design.calibrated = mass_cell(&design, vehicle.quarter_car.m_s_kg);
        Ok(design)
    }

    /// The vehicle this design is for.
    pub fn vehicle(&self) -> &VehicleConfig {
        &self.vehicle
    }

    /// The settings this design was made with.
    pub fn settings(&self) -> &KalmanSettings {
        &self.settings
    }

    /// The wheel this design is for: (unsprung mass kg, tyre stiffness N/m).
    pub fn wheel(&self) -> (f64, f64) {
        let q = &self.vehicle.quarter_car;
        (q.m_us_kg, q.k_t_n_per_m)
    }

    /// The same design for the same vehicle with another wheel: unsprung mass `m_us_kg` and
    /// tyre stiffness `k_t_n_per_m` (what [`WheelRefitObserver`](crate::observe::WheelRefitObserver)
    /// swaps in). Allocates and solves the Riccati equations again: not for the per-sample path.
    pub fn with_wheel(&self, m_us_kg: f64, k_t_n_per_m: f64) -> Result<KalmanDesign> {
        let mut vehicle = self.vehicle.clone();
        vehicle.quarter_car.m_us_kg = m_us_kg;
        vehicle.quarter_car.k_t_n_per_m = k_t_n_per_m;
        KalmanDesign::new(&vehicle, &self.settings)
    }

    /// Look-ahead of the fixed-lag smoother, samples.
    pub fn lag_samples(&self) -> usize {
        self.lag
    }

    /// The share of a w = 2 road's power between `lo` and `hi` cycles/m that reaches the road
    /// estimate at speed `v_mps` (1 = all of it).
    ///
    /// The filter and the smoother are linear and fixed by the design, so their transfer from
    /// the road to the estimate is exact for the model: the quarter car from the road height to
    /// the three sensors, G(jω) (the measured force drops out: the filter subtracts its effect
    /// as the car feels it), then the steady-state filter's prediction and innovations and the
    /// smoother's gains, E(e^{jωT}). The share is |E G|² averaged over the band with the road's
    /// n⁻² weight (16 points in log n), at the two grid speeds around `v_mps` and interpolated
    /// as the gains are; frequencies at or above the Nyquist frequency do not count.
    pub fn road_power_share(&self, lo: f64, hi: f64, v_mps: f64) -> f64 {
        const POINTS: usize = 16;
        let (i, w) = self.locate(v_mps);
        let fs = self.sample_rate_hz;
        // Per grid speed around v: Σ |T|²/n and Σ 1/n (log-spaced points: n⁻² dn = n⁻¹ d ln n).
        let (mut num, mut den) = ([0.0; 2], 0.0);
        for j in 0..POINTS {
            let n = lo * (hi / lo).powf((j as f64 + 0.5) / POINTS as f64);
            let f = n * v_mps.abs();
            if !(f > 0.0 && f < 0.5 * fs) {
                continue;
            }
            // The car's response is the same for both grid speeds: solved once.
            let sensors = self.road_to_sensors(f);
            for (side, gi) in [i, i + 1].into_iter().enumerate() {
                let power = sensors
                    .as_ref()
                    .and_then(|y| self.estimate_power(gi, f, y))
                    .unwrap_or(1.0);
                num[side] += power / n;
            }
            den += 1.0 / n;
        }
        let share_at = |side: usize| if den > 0.0 { num[side] / den } else { 1.0 };
        let share = share_at(0) * (1.0 - w) + share_at(1) * w;
        if share.is_finite() && share > 0.0 {
            share
        } else {
            1.0
        }
    }

    /// One-sided temporal power spectral density, m²/Hz, of the road estimate's error that the
    /// sensors' noise causes at `f_hz` and speed `v_mps`: the noise the filter is designed for
    /// (white, each channel's standard deviation per sample) through the same filter and
    /// smoother transfer as [`KalmanDesign::road_power_share`]. The damper force's noise enters
    /// as the car's response to it, which the filter takes for the car's own motion: the error
    /// is −E G_F δF (G_F the car's force-to-sensor response). Interpolated between the grid
    /// speeds around `v_mps` as the gains are; 0 at or above the Nyquist frequency or where the
    /// transfer cannot be solved.
    pub fn noise_psd(&self, f_hz: f64, v_mps: f64) -> f64 {
        let fs = self.sample_rate_hz;
        if !(f_hz > 0.0 && f_hz < 0.5 * fs) {
            return 0.0;
        }
        let noise = assumed_noise(&self.vehicle, &self.settings);
        // White noise of variance σ² per sample: one-sided density 2σ²/fs.
        let density = |sd: f64| 2.0 * sd * sd / fs;
        let unit = |c: usize| {
            SVector::<Complex, N_MEAS>::from_fn(|r, _| {
                Complex::new(f64::from(u8::from(r == c)), 0.0)
            })
        };
        let sensors = [unit(0), unit(1), unit(2)];
        // Without the car's force response (a singular car) the force's part is left out.
        let force = self.force_to_sensors(f_hz);
        let force_sd = if force.is_some() { noise.force_n } else { 0.0 };
        let force = force.unwrap_or_default();
        let sds = [noise.acc_mps2, noise.acc_mps2, noise.pos_m, force_sd];
        let (i, w) = self.locate(v_mps);
        let at = |gi: usize| -> f64 {
            let powers =
                self.estimate_powers(gi, f_hz, [&sensors[0], &sensors[1], &sensors[2], &force]);
            powers
                .iter()
                .zip(sds)
                .map(|(p, sd)| p.unwrap_or(0.0) * density(sd))
                .sum()
        };
        let psd = at(i) * (1.0 - w) + at(i + 1) * w;
        if psd.is_finite() { psd.max(0.0) } else { 0.0 }
    }

    /// The three sensors' response to a unit damper force at `f_hz`: the car driven through
    /// the force's input column, plus the direct part D. `None` where the car's matrix is
    /// singular.
    fn force_to_sensors(&self, f_hz: f64) -> Option<SVector<Complex, N_MEAS>> {
        let (a, b, h, d) = continuous(&self.quarter_car, 0.0, 0.0, 0.0);
        car_to_sensors(f_hz, &a, &h, |r| b[r], |r| d[r])
    }

    /// The three sensors' response to a unit road height at `f_hz`: the car driven by the road
    /// through the tyre (the road states' column of A), plus the road's own column of H.
    /// `None` where the car's matrix is singular.
    fn road_to_sensors(&self, f_hz: f64) -> Option<SVector<Complex, N_MEAS>> {
        let (a, _, h, _) = continuous(&self.quarter_car, 0.0, 0.0, 0.0);
        car_to_sensors(f_hz, &a, &h, |r| a[(r, ROAD_LO)], |r| h[(r, ROAD_LO)])
    }

    /// |E(e^{jωT}) y|² of [`KalmanDesign::road_power_share`]: the road estimate's power for the
    /// sensor signals `y` at `f_hz`, through the filter and smoother of grid speed `gi`.
    fn estimate_power(&self, gi: usize, f_hz: f64, y: &SVector<Complex, N_MEAS>) -> Option<f64> {
        self.estimate_powers(gi, f_hz, [y])[0]
    }

    /// [`KalmanDesign::estimate_power`] for several sensor signals at once: the filter's
    /// system at `f_hz` is factored once for all of them.
    fn estimate_powers<const N: usize>(
        &self,
        gi: usize,
        f_hz: f64,
        ys: [&SVector<Complex, N_MEAS>; N],
    ) -> [Option<f64>; N] {
        let real = |x: f64| Complex::new(x, 0.0);
        let omega = std::f64::consts::TAU * f_hz;
        // The filter: x⁻ₖ₊₁ = Φ(I − K H) x⁻ₖ + Φ K yₖ, νₖ = yₖ − H x⁻ₖ; the estimate of sample
        // k is its predicted road plus Σᵢ gᵢ νₖ₊ᵢ.
        let point = &self.points[gi];
        let z = Complex::new(0.0, omega / self.sample_rate_hz).exp();
        // The real parts in real arithmetic, and one solve instead of an inverse and products:
        // the table of shares is a few thousand of these at every design.
        let closed = point.phi * (Mat5::identity() - point.k * self.h);
        let phi_k = point.phi * point.k;
        let system = SMatrix::<Complex, N_STATES, N_STATES>::from_fn(|r, c| {
            let diagonal = if r == c { z } else { real(0.0) };
            diagonal - real(closed[(r, c)])
        })
        .lu();
        let hc = self.h.map(real);
        let len = self.lag + 1;
        let gains = &self.smoother[gi * len..(gi + 1) * len];
        ys.map(|y| {
            let drive = SVector::<Complex, N_STATES>::from_fn(|r, _| {
                (0..N_MEAS).fold(real(0.0), |acc, c| acc + y[c] * phi_k[(r, c)])
            });
            let predicted = system.solve(&drive)?;
            let innovation = y - hc * predicted;
            let mut estimate = predicted[ROAD_LO] + predicted[ROAD_HI];
            let mut advance = real(1.0);
            for g in gains {
                estimate += (real(g[0]) * innovation[0]
                    + real(g[1]) * innovation[1]
                    + real(g[2]) * innovation[2])
                    * advance;
                advance *= z;
            }
            Some(estimate.norm_sqr())
        })
    }

    /// Steady-state measurement-update gain K at speed `v_mps` (interpolated as in the
    /// observer's step).
    pub fn gain_at(&self, v_mps: f64) -> SMatrix<f64, N_STATES, N_MEAS> {
        let (i, w) = self.locate(v_mps);
        let p = &self.points;
        p[i].k * (1.0 - w) + p[i + 1].k * w
    }
}

impl KalmanObserver {
    /// Designs the observer for `vehicle` and starts one corner on it
    /// ([`KalmanDesign::new`], then [`KalmanObserver::from_design`]).
    pub fn new(vehicle: &VehicleConfig, settings: &KalmanSettings) -> Result<Self> {
        let design = KalmanDesign::new(vehicle, settings)?;
        Ok(KalmanObserver::from_design(Arc::new(design)))
    }

    /// One corner on `design`, its state fresh; allocates the smoother's buffers here only.
    pub fn from_design(design: Arc<KalmanDesign>) -> Self {
        let lag = design.lag;
        let at_rest = design.locate(0.0);
        KalmanObserver {
            adapter: design.adapter.clone(),
            cell: design.calibrated,
            phi_pair: None,
            x_post: Vec5::zeros(),
            f_prev: 0.0,
            v_prev: 0.0,
            gaps: GapWatch::new(design.sample_rate_hz),
            start: StartPhase::Pending,
            start_p: Mat5::zeros(),
            started: false,
            since_reset: 0,
            over_nis: 0,
            last_nis: 0.0,
            k: 0,
            slot: 0,
            health: ObserverHealth::default(),
            ring_prior_road: vec![0.0; lag + 1],
            ring_nu: vec![[0.0; N_MEAS]; 2 * (lag + 1)],
            ring_loc: vec![at_rest; lag + 1],
            ring_valid: vec![false; lag + 1],
            last_loc: (0.0, at_rest.0, at_rest.1),
            standstill: StandstillBias::new(&design.settings.sensor_offsets, design.sample_rate_hz),
            design,
        }
    }

    /// The design this corner runs on (shared with the other corners built from it).
    pub fn design(&self) -> &Arc<KalmanDesign> {
        &self.design
    }

    /// Runs this corner on `design` from the next sample on, keeping its state (the state
    /// means the same in every design of the car), its sprung-mass estimate and its look-ahead
    /// buffers; returns the design it replaces. Refused (returning `design` and changing
    /// nothing) when the designs differ in sample rate or look-ahead. Allocates nothing.
    pub fn replace_design(&mut self, design: Arc<KalmanDesign>) -> Arc<KalmanDesign> {
        if design.lag != self.design.lag || design.sample_rate_hz != self.design.sample_rate_hz {
            return design;
        }
        let m_s = self.cell.m_s_kg;
        let old = std::mem::replace(&mut self.design, design);
        self.cell = mass_cell(&self.design, m_s);
        self.phi_pair = None;
        old
    }

    /// The sprung mass the model uses now, kg (the online estimate when adapting).
    pub fn sprung_mass(&self) -> f64 {
        self.cell.m_s_kg
    }

    /// The mass adaptation, when enabled (its raw estimate and bounds, for diagnosis).
    pub fn mass_adapter(&self) -> Option<&MassAdapter> {
        self.adapter.as_ref()
    }

    /// Normalised innovation squared of the latest complete sample (χ²₃ under the model: mean 3
    /// when the model and noise levels fit the data), for health monitoring.
    pub fn last_nis(&self) -> f64 {
        self.last_nis
    }

    /// Current a-posteriori state estimate [z_s, ż_s, z_us, ż_us, z_lo, z_hi, ∫z_hi, b_us, δ].
    pub fn state(&self) -> [f64; N_STATES] {
        let mut out = [0.0; N_STATES];
        out.copy_from_slice(self.x_post.as_slice());
        out
    }

    /// Restarts the state at `m`: the car at rest on a level road, its suspension where the
    /// deflection sensor says less the offset known so far. The sensors' offsets are kept when
    /// `keep_offsets` (a gap in the data does not change the sensors), else forgotten.
    fn reset(&mut self, m: &Measurement, keep_offsets: bool) {
        let offsets = OFFSET_STATES.map(|i| self.x_post[i]);
        self.x_post = Vec5::zeros();
        if keep_offsets && offsets.iter().all(|x| x.is_finite()) {
            for (i, x) in OFFSET_STATES.into_iter().zip(offsets) {
                self.x_post[i] = x;
            }
        }
        if m.z_def_m.is_finite() {
            self.x_post[0] = m.z_def_m - self.x_post[OFFSET_Z_DEF];
        }
        self.since_reset = 0;
        self.over_nis = 0;
        self.start = StartPhase::Pending;
        self.ring_nu.fill([0.0; N_MEAS]);
        self.ring_valid.fill(false);
        self.ring_prior_road.fill(0.0);
    }

    /// Stores the innovation of ring slot `slot` (in both of its places).
    fn store_innovation(&mut self, slot: usize, nu: [f64; N_MEAS]) {
        let len = self.design.lag + 1;
        self.ring_nu[slot] = nu;
        self.ring_nu[slot + len] = nu;
    }

    /// Smoothed road for sample `j` given innovations up to sample `last` (j ≤ last ≤ j + lag).
    fn smoothed(&self, sj: usize, n: usize) -> f64 {
        let len = self.design.lag + 1;
        let (gi, w) = self.ring_loc[sj];
        let ga = &self.design.smoother[gi * len..(gi + 1) * len];
        let gb = &self.design.smoother[(gi + 1) * len..(gi + 2) * len];
        let (mut sa, mut sb) = (0.0, 0.0);
        let taps = (n + 1).min(len);
        for ((a, b), nu) in ga[..taps]
            .iter()
            .zip(&gb[..taps])
            .zip(&self.ring_nu[sj..sj + taps])
        {
            sa += a[0] * nu[0] + a[1] * nu[1] + a[2] * nu[2];
            sb += b[0] * nu[0] + b[1] * nu[1] + b[2] * nu[2];
        }
        let z = self.ring_prior_road[sj] + (1.0 - w) * sa + w * sb;
        if z.is_finite() { z } else { 0.0 }
    }

    /// The smoothed output for sample `j` given innovations up to sample `last`
    /// (j ≤ last ≤ j + lag).
    fn output_for(&self, j: u64, last: u64) -> RoadOutput {
        let sj = (j % (self.design.lag as u64 + 1)) as usize;
        self.output_at(sj, (last - j) as usize)
    }

    /// The smoothed output of the sample in ring slot `sj`, given the `n` innovations after it.
    fn output_at(&self, sj: usize, n: usize) -> RoadOutput {
        RoadOutput {
            z_r_hat_m: self.smoothed(sj, n),
            valid: self.ring_valid[sj],
        }
    }

    /// Advances the state over `n` samples that did not arrive (prediction only, the force
    /// held), at speed `v`.
    fn predict_through(&mut self, n: usize, v: f64) {
        let (gi, w) = self.locate(v);
        for _ in 0..n {
            let phi_x = self.predicted(gi, w);
            self.x_post = phi_x + (self.cell.gamma0 + self.cell.gamma1) * self.f_prev;
            if self.start == StartPhase::Running {
                let p = self.start_p;
                self.start_p = self.covariance_predicted(gi, w, &p);
            }
        }
    }

    /// Φ P Φᵀ + Q at speed cell (gi, w) and the model's sprung mass: the covariance `p` of one
    /// sample carried into the next.
    fn covariance_predicted(&mut self, gi: usize, w: f64, p: &Mat5) -> Mat5 {
        let phi = {
            let (a, b) = self.phi_at(gi);
            a * (1.0 - w) + b * w
        };
        let (qa, qb) = (&self.design.points[gi].q, &self.design.points[gi + 1].q);
        let next = phi * p * phi.transpose() + qa * (1.0 - w) + qb * w;
        (next + next.transpose()) * 0.5
    }

    /// While the filter starts: this sample's prior covariance, gain and inverse innovation
    /// covariance (None once settled, or where the innovation covariance is singular: the
    /// steady-state gains then apply).
    fn starting_gain(&mut self, gi: usize, w: f64) -> Option<(Mat5, Mat53, Mat3)> {
        let p_prior = match std::mem::replace(&mut self.start, StartPhase::Settled) {
            StartPhase::Settled => return None,
            StartPhase::Running => {
                let p = self.start_p;
                self.covariance_predicted(gi, w, &p)
            }
            StartPhase::Pending => {
                // The steady state's covariance for the car and the road, the offsets unknown;
                // and so the suspension's deflection, which the sensor reads with its offset.
                let (pa, pb) = (&self.design.points[gi], &self.design.points[gi + 1]);
                let mut p = pa.p * (1.0 - w) + pb.p * w;
                let offsets = &self.design.settings.sensor_offsets;
                for (state, initial, _) in offsets.states() {
                    p.row_mut(state).fill(0.0);
                    p.column_mut(state).fill(0.0);
                    p[(state, state)] = initial * initial;
                }
                p[(0, 0)] += offsets.initial_z_def_m * offsets.initial_z_def_m;
                p
            }
        };
        let h = &self.cell.h;
        let s_inv = (h * p_prior * h.transpose() + self.design.r).try_inverse()?;
        let k = p_prior * h.transpose() * s_inv;
        Some((p_prior, k, s_inv))
    }

    /// Ends a starting sample: its a-posteriori covariance from `p_prior` and the gain `k` it
    /// was measured with (Joseph form; the prior itself when it was not measured), kept for the
    /// next sample unless it has settled to the steady state's.
    fn settle_start(&mut self, p_prior: &Mat5, k: Option<&Mat53>) {
        let p_post = match k {
            Some(k) => {
                let i_kh = Mat5::identity() - k * self.cell.h;
                let p = i_kh * p_prior * i_kh.transpose() + k * self.design.r * k.transpose();
                (p + p.transpose()) * 0.5
            }
            None => *p_prior,
        };
        let settled = self.since_reset >= self.design.learn_samples;
        self.start = if settled || !p_post.iter().all(|x| x.is_finite()) {
            StartPhase::Settled
        } else {
            self.start_p = p_post;
            StartPhase::Running
        };
    }

    /// Φ x_post at speed cell (gi, w) and the model's sprung mass.
    #[inline]
    fn predicted(&mut self, gi: usize, w: f64) -> Vec5 {
        let x = self.x_post;
        let (a, b) = self.phi_at(gi);
        (a * x) * (1.0 - w) + (b * x) * w
    }

    /// Φ at grid speeds `gi` and `gi + 1` and the model's sprung mass. With the mass adapted it
    /// is bilinear in (log speed, 1/m_s): the mass blend is kept while the speed stays between
    /// the same grid points and the mass in use does not change.
    fn phi_at(&mut self, gi: usize) -> (&Mat5, &Mat5) {
        let Some(t) = &self.design.mass else {
            let p = &self.design.points;
            return (&p[gi].phi, &p[gi + 1].phi);
        };
        let (j, u, n) = (self.cell.j, self.cell.u, t.n);
        let key = (gi, j, u.to_bits());
        if self.phi_pair.as_ref().is_some_and(|(k, _)| *k != key) {
            self.phi_pair = None;
        }
        let at = |i: usize| t.phi[i * n + j] * (1.0 - u) + t.phi[i * n + j + 1] * u;
        let pair = &self
            .phi_pair
            .get_or_insert_with(|| (key, [at(gi), at(gi + 1)]))
            .1;
        (&pair[0], &pair[1])
    }

    /// Grid index and weight of speed `v` (the last one kept).
    fn locate(&mut self, v: f64) -> (usize, f64) {
        let (v_last, i, w) = self.last_loc;
        if v.to_bits() == v_last.to_bits() {
            return (i, w);
        }
        let (i, w) = self.design.locate(v);
        self.last_loc = (v, i, w);
        (i, w)
    }
}

impl RoadObserver for KalmanObserver {
    fn step(&mut self, m: &Measurement) -> Option<RoadOutput> {
        let complete = m.v_mps.is_finite()
            && m.zdd_s_mps2.is_finite()
            && m.zdd_us_mps2.is_finite()
            && m.z_def_m.is_finite()
            && m.f_damper_n.is_finite();
        let v = if m.v_mps.is_finite() {
            m.v_mps.abs()
        } else {
            self.v_prev
        };
        let f = if m.f_damper_n.is_finite() {
            m.f_damper_n
        } else {
            self.f_prev
        };
        let missing = self.gaps.missing_before(m.t_s);
        if !self.started {
            self.started = true;
            self.f_prev = f;
            self.reset(m, false);
        } else if missing > 0 {
            // Samples are missing (a dropped row, a logger pause): stepping over them as if
            // they had not been would leave a state inconsistent with the next sample.
            self.health.missing_samples += missing;
            if missing <= MAX_PREDICTED_GAP {
                self.predict_through(missing as usize, self.v_prev);
            } else {
                self.health.resets += 1;
                self.f_prev = f;
                self.reset(m, true);
            }
        }
        let (gi, w) = self.locate(v);
        // Prediction into this sample (first-order hold on the force).
        let phi_x = self.predicted(gi, w);
        let starting = self.starting_gain(gi, w);
        let (pa, pb) = (&self.design.points[gi], &self.design.points[gi + 1]);
        let cell = &self.cell;
        let x_prior = phi_x + cell.gamma0 * self.f_prev + cell.gamma1 * f;
        let mut nu = Vec3::zeros();
        let mut ok = complete;
        if complete {
            self.standstill.observe(v, m.zdd_s_mps2, m.zdd_us_mps2);
            let zdd_s = m.zdd_s_mps2 - self.standstill.bias;
            let y = Vec3::new(zdd_s, m.zdd_us_mps2, m.z_def_m);
            nu = y - cell.h * x_prior - cell.d * f;
            let nis = match &starting {
                Some((_, _, s_inv)) => (nu.transpose() * s_inv * nu)[0],
                None => {
                    let nis_a = (nu.transpose() * pa.s_inv * nu)[0];
                    let nis_b = (nu.transpose() * pb.s_inv * nu)[0];
                    (1.0 - w) * nis_a + w * nis_b
                }
            };
            self.last_nis = if nis.is_finite() { nis } else { f64::MAX };
            if nis <= self.design.divergence_nis {
                self.over_nis = 0;
            } else {
                // A gross outlier is not let into the state; persistent ones mean divergence.
                self.over_nis += 1;
                nu = Vec3::zeros();
                ok = false;
            }
        } else {
            self.health.missing_samples += 1;
        }
        let k_gain = match &starting {
            Some((_, k, _)) => *k,
            None => pa.k * (1.0 - w) + pb.k * w,
        };
        if let Some((p_prior, k, _)) = starting {
            let measured = complete && ok;
            self.settle_start(&p_prior, measured.then_some(&k));
        }
        let x_post = x_prior + k_gain * nu;
        // |x| < 1e3 is false for NaN and ±∞ too; on the slice, not nalgebra's iterator (a
        // hundred instructions for five numbers).
        let diverged = !x_post.as_slice().iter().all(|x| x.abs() < 1e3)
            || self.over_nis >= self.design.divergence_samples;
        let slot = self.slot;
        if diverged {
            self.health.resets += 1;
            self.reset(m, false);
            ok = false;
            self.ring_prior_road[slot] = self.x_post[ROAD_LO] + self.x_post[ROAD_HI];
            self.store_innovation(slot, [0.0; N_MEAS]);
        } else {
            self.x_post = x_post;
            self.ring_prior_road[slot] = x_prior[ROAD_LO] + x_prior[ROAD_HI];
            self.store_innovation(slot, [nu[0], nu[1], nu[2]]);
        }
        self.ring_loc[slot] = (gi, w);
        self.ring_valid[slot] = ok && self.since_reset >= self.design.settle_samples;
        if let Some(a) = self.adapter.as_mut() {
            // The new mass applies from the next prediction on.
            let in_use = self.cell.m_s_kg;
            if a.update(m) && (a.m_s_kg() - in_use).abs() > MASS_APPLY_TOLERANCE * in_use {
                self.cell.set_mass(&self.design, a.m_s_kg());
            }
            self.health.adaptation_resets = a.resets();
        }
        self.since_reset = self.since_reset.saturating_add(1);
        self.f_prev = f;
        self.v_prev = v;
        let k = self.k;
        self.k += 1;
        // The next slot is also that of sample k − lag, the one whose look-ahead is now full.
        self.slot = if slot == self.design.lag { 0 } else { slot + 1 };
        if k < self.design.lag as u64 {
            return None;
        }
        Some(self.output_at(self.slot, self.design.lag))
    }

    fn lag_samples(&self) -> usize {
        self.design.lag
    }

    fn finish(&mut self, out: &mut dyn FnMut(RoadOutput)) {
        if self.k == 0 {
            return;
        }
        let last = self.k - 1;
        let lag = self.design.lag as u64;
        let first = (last + 1).saturating_sub(lag);
        for j in first..=last {
            out(self.output_for(j, last));
        }
        // Everything is flushed; a further step starts a new lag window.
        self.k = 0;
        self.slot = 0;
        self.started = false;
    }

    fn health(&self) -> ObserverHealth {
        ObserverHealth {
            moving_stops: self.standstill.moving_stops,
            ..self.health
        }
    }

    fn sprung_mass_kg(&self) -> Option<f64> {
        Some(self.cell.m_s_kg)
    }

    /// Read off the stops so far (see [`SensorOffsetModel::standstill_below_mps`]).
    fn body_accel_bias_mps2(&self) -> Option<f64> {
        Some(self.standstill.bias)
    }

    fn wheel(&self) -> Option<(f64, f64)> {
        Some(self.design.wheel())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::Estimate;

    fn prior() -> RoadPrior {
        RoadPrior::from_settings(&KalmanSettings::default(), 1.0)
    }

    fn sedan() -> VehicleConfig {
        let mut v = VehicleConfig::preset("sedan").unwrap();
        v.noise = SensorNoise::REALISTIC;
        v
    }

    /// Iterates the Riccati difference equation until it stops changing: the independent
    /// computation the doubling solution is checked against.
    fn riccati_iterate(m: &DiscreteModel) -> Mat5 {
        let mut p = m.q;
        for _ in 0..2_000_000 {
            let s = m.h * p * m.h.transpose() + m.r;
            let k = p * m.h.transpose() * s.try_inverse().unwrap();
            let post = (Mat5::identity() - k * m.h) * p;
            let next = m.phi * post * m.phi.transpose() + m.q;
            let next = (next + next.transpose()) * 0.5;
            let change = (next - p).norm() / next.norm();
            p = next;
            if change < 1e-13 {
                break;
            }
        }
        p
    }

    #[test]
    fn doubling_gain_matches_riccati_iteration() {
        let v = sedan();
        // The iteration is the check where it converges: without the offset states. With
        // them (the wheel accelerometer's offset is barely observable, its time constant is
        // hours) it stalls before the fixed point, and the doubling's own residual is the check.
        for (speed, offsets) in [3.0, 8.333, 25.0].into_iter().flat_map(|s| {
            [
                (s, SensorOffsetModel::NONE),
                (s, SensorOffsetModel::default()),
            ]
        }) {
            let m = DiscreteModel::new(&v.quarter_car, &v.noise, &offsets, &prior(), speed, 0.005);
            let p_sda = solve_filter_dare(&m.phi, &m.h, &m.q, &m.r).unwrap();
            let gain = |p: &Mat5| {
                let s = m.h * p * m.h.transpose() + m.r;
                p * m.h.transpose() * s.try_inverse().unwrap()
            };
            if offsets == SensorOffsetModel::NONE {
                let (k1, k2) = (gain(&p_sda), gain(&riccati_iterate(&m)));
                let rel = (k1 - k2).norm() / k2.norm();
                assert!(rel < 1e-6, "speed {speed}: relative gain difference {rel}");
            }
            // The DARE residual of the doubling solution is tiny.
            let s = m.h * p_sda * m.h.transpose() + m.r;
            let res = m.phi * p_sda * m.phi.transpose()
                - m.phi
                    * p_sda
                    * m.h.transpose()
                    * s.try_inverse().unwrap()
                    * m.h
                    * p_sda
                    * m.phi.transpose()
                + m.q
                - p_sda;
            // The barely observable wheel-accelerometer offset leaves the doubling's last steps
            // a relative change of about 1e-8; the solver accepts 1e-5.
            let tolerance = if offsets == SensorOffsetModel::NONE {
                1e-8
            } else {
                1e-7
            };
            assert!(
                res.norm() < tolerance * p_sda.norm(),
                "speed {speed}: residual {}",
                res.norm() / p_sda.norm()
            );
        }
    }

    #[test]
    fn discretisation_matches_fine_euler_integration() {
        let v = sedan();
        let p = &v.quarter_car;
        let dt = 0.005;
        let m = DiscreteModel::new(
            p,
            &SensorNoise::NONE,
            &SensorOffsetModel::default(),
            &prior(),
            10.0,
            dt,
        );
        let (a, b, _, _) = continuous(
            p,
            std::f64::consts::TAU * 0.01 * 10.0,
            std::f64::consts::TAU * 0.25 * 10.0,
            prior().alignment_pole(),
        );
        // Linear force ramp from f0 to f1 over one sample, integrated with tiny RK4 steps.
        let (f0, f1) = (120.0, -80.0);
        let x0 = Vec5::from_column_slice(&[
            0.01, -0.2, 0.003, 0.5, 0.02, 0.003, -0.001, 0.05, -0.03, 0.002,
        ]);
        let n = 2000;
        let hstep = dt / n as f64;
        let mut x = x0;
        let rhs = |x: &Vec5, t: f64| a * x + b * (f0 + (f1 - f0) * t / dt);
        for i in 0..n {
            let t = i as f64 * hstep;
            let k1 = rhs(&x, t);
            let k2 = rhs(&(x + k1 * (hstep / 2.0)), t + hstep / 2.0);
            let k3 = rhs(&(x + k2 * (hstep / 2.0)), t + hstep / 2.0);
            let k4 = rhs(&(x + k3 * hstep), t + hstep);
            x += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (hstep / 6.0);
        }
        let xd = m.phi * x0 + m.gamma0 * f0 + m.gamma1 * f1;
        assert!((xd - x).norm() < 1e-9 * x.norm(), "{xd} vs {x}");
    }

    /// The default settings with the sprung mass held at the calibrated one, and no sensor
    /// offsets: the filter its theory describes (its offsets, unknown at the start, take the
    /// first seconds to settle, which these short noise-free drives are).
    fn fixed_mass() -> KalmanSettings {
        KalmanSettings {
            mass_adaptation: MassAdaptSettings {
                enabled: false,
                ..MassAdaptSettings::default()
            },
            sensor_offsets: SensorOffsetModel::NONE,
            ..KalmanSettings::default()
        }
    }

    /// The `sine` scenario of `design`'s car with a sine road of `freq_hz` and `amp_m` (0 = a
    /// flat road), `duration_s` long if given, simulated with `opts`; and the observer's road
    /// estimate of every sample.
    fn sine_road_estimates(
        design: &Arc<KalmanDesign>,
        freq_hz: f64,
        amp_m: f64,
        duration_s: Option<f64>,
        opts: &crate::sim::quarter_car::SimulationOptions,
    ) -> (crate::drive::Drive, Vec<f64>) {
        let car = design.vehicle();
        let mut spec = crate::sim::scenario::build_scenario("sine", car, 1).unwrap();
        if let Some(d) = duration_s {
            spec.duration_s = d;
        }
        spec.road.temporal = Some(crate::sim::TemporalRoadSpec::Sine { freq_hz, amp_m });
        let drive = crate::sim::quarter_car::simulate(&spec, &car.quarter_car, opts, None).unwrap();
        let mut obs = KalmanObserver::from_design(Arc::clone(design));
        let mut est = Vec::new();
        for s in &drive.samples {
            if let Some(o) = obs.step(&s.m) {
                est.push(o.z_r_hat_m);
            }
        }
        obs.finish(&mut |o| est.push(o.z_r_hat_m));
        (drive, est)
    }

    #[test]
    fn the_road_power_share_is_what_the_observer_passes_of_a_sine_road() {
        // Sine roads, noise-free: the estimate's power at the sine's frequency over the road's
        // (a lock-in on both, after the start) is |T(f)|², which a band a thousandth of an
        // octave wide around it gives — also far below the body mode, where it is well under 1.
        let v = sedan();
        let design = Arc::new(KalmanDesign::new(&v, &fixed_mass()).unwrap());
        let opts = crate::sim::quarter_car::SimulationOptions::default();
        let mut shares = Vec::new();
        for f in [0.3, 0.7, 7.0, 20.0] {
            let (drive, est) = sine_road_estimates(&design, f, 0.01, None, &opts);
            let lock_in = |x: &dyn Fn(usize) -> f64| -> f64 {
                let (mut c, mut q) = (0.0, 0.0);
                for (k, s) in drive.samples.iter().enumerate().skip(2000) {
                    let ph = std::f64::consts::TAU * f * s.m.t_s;
                    c += x(k) * ph.cos();
                    q += x(k) * ph.sin();
                }
                c * c + q * q
            };
            let truth = |k: usize| drive.samples[k].z_r_true_m.unwrap_or(f64::NAN);
            let measured = lock_in(&|k| est[k]) / lock_in(&truth);
            let speed = drive.samples[3000].m.v_mps;
            let n = f / speed;
            let predicted = design.road_power_share(n * 0.9995, n * 1.0005, speed);
            assert!(
                (measured / predicted - 1.0).abs() < 0.02,
                "{f} Hz: measured {measured:.4}, predicted {predicted:.4}"
            );
            shares.push(predicted);
        }
        assert!(shares[0] < 0.95, "far below the body mode: {shares:?}");
        // Over the band a block reads, the observer passes most of the road at every speed.
        for speed in [2.0, 8.0, 20.0, 40.0] {
            for (lo, hi) in [(0.0625, 0.125), (0.25, 0.5), (1.0, 2.0)] {
                let share = design.road_power_share(lo, hi, speed);
                assert!((0.8..1.1).contains(&share), "{lo}-{hi} at {speed}: {share}");
            }
        }
    }

    #[test]
    fn the_noise_density_is_what_the_sensors_noise_puts_into_the_estimate() {
        // A flat road driven with noisy sensors: the estimate is the noise's alone, and its
        // band powers (Welch) are what the design's density integrates to.
        for car in ["sedan", "inove"] {
            let mut v = VehicleConfig::preset(car).unwrap();
            v.noise = SensorNoise::REALISTIC;
            let design = Arc::new(KalmanDesign::new(&v, &fixed_mass()).unwrap());
            let opts = crate::sim::quarter_car::SimulationOptions {
                noise: SensorNoise::REALISTIC,
                noise_seed: 7,
                ..Default::default()
            };
            let (drive, est) = sine_road_estimates(&design, 1.0, 0.0, Some(400.0), &opts);
            let speed = drive.samples[3000].m.v_mps;
            let psd = crate::dsp::psd::welch(
                &est[2000..],
                v.sample_rate_hz,
                &crate::dsp::psd::WelchSettings::new(8192),
            )
            .unwrap();
            for (lo, hi) in [(0.3, 0.6), (1.0, 2.0), (4.0, 8.0), (15.0, 30.0)] {
                let measured = psd.band_power(lo, hi);
                let points = 64;
                let predicted: f64 = (0..points)
                    .map(|j| {
                        let f = lo * (hi / lo).powf((j as f64 + 0.5) / points as f64);
                        design.noise_psd(f, speed) * f * (hi / lo).ln() / points as f64
                    })
                    .sum();
                assert!(
                    (measured / predicted - 1.0).abs() < 0.15,
                    "{car} {lo}-{hi} Hz: measured {measured:.3e}, predicted {predicted:.3e}"
                );
            }
        }
    }

    #[test]
    fn grid_solved_on_threads_comes_back_in_index_order() {
        let squares = solve_grid(101, |i| i * i);
        assert_eq!(squares, (0..101).map(|i| i * i).collect::<Vec<_>>());
        assert!(solve_grid(0, |i| i).is_empty());
    }

    #[test]
    fn settings_are_validated_by_name() {
        let refused_as = |s: KalmanSettings| match s.validate() {
            Err(EstimatorError::OutOfRange { name, .. }) => name,
            other => panic!("{other:?}"),
        };
        let offsets = |o: SensorOffsetModel| KalmanSettings {
            sensor_offsets: o,
            ..KalmanSettings::default()
        };
        let smoother = KalmanSettings {
            smoother_lag_s: -1.0,
            ..KalmanSettings::default()
        };
        assert_eq!(refused_as(smoother), "smoother_lag_s");
        let learn = offsets(SensorOffsetModel {
            learn_s: f64::NAN,
            ..SensorOffsetModel::default()
        });
        assert_eq!(refused_as(learn), "sensor_offsets.learn_s");
        let standstill = offsets(SensorOffsetModel {
            standstill_below_mps: 5.0,
            ..SensorOffsetModel::default()
        });
        assert_eq!(
            refused_as(standstill),
            "sensor_offsets.standstill_below_mps"
        );
        KalmanSettings::default().validate().unwrap();
    }

    #[test]
    fn corners_sharing_a_design_run_as_if_each_were_built_alone() {
        let v = sedan();
        let settings = KalmanSettings::default();
        let design = Arc::new(KalmanDesign::new(&v, &settings).unwrap());
        let mut front = KalmanObserver::from_design(Arc::clone(&design));
        let mut rear = KalmanObserver::from_design(Arc::clone(&design));
        let mut alone = KalmanObserver::new(&v, &settings).unwrap();
        // Two different drives interleaved on one design: neither sees the other's state.
        let (a, b) = (simulated("speed-step", 3), simulated("bumps", 4));
        let mut compared = 0;
        for (sa, sb) in a.iter().zip(b.iter().cycle()) {
            let out = front.step(&sa.m);
            rear.step(&sb.m);
            assert_eq!(out, alone.step(&sa.m));
            compared += usize::from(out.is_some());
        }
        assert!(compared > a.len() / 2);
        assert_eq!(front.sprung_mass_kg(), alone.sprung_mass_kg());
        assert!(Arc::ptr_eq(front.design(), rear.design()));
    }

    #[test]
    fn missing_and_garbage_inputs_never_give_nan() {
        let v = sedan();
        let mut obs = KalmanObserver::new(&v, &KalmanSettings::default()).unwrap();
        let mut outs = Vec::new();
        for k in 0..2000 {
            let mut m = Measurement {
                t_s: k as f64 * 0.005,
                v_mps: 10.0,
                ..Measurement::default()
            };
            match k % 7 {
                0 => m.zdd_us_mps2 = f64::NAN,
                1 => m.f_damper_n = f64::INFINITY,
                2 => m.zdd_s_mps2 = 1e300,
                _ => {}
            }
            if (1000..1100).contains(&k) {
                // A sensor stuck far off: persistent gross innovations, i.e. divergence.
                m.zdd_us_mps2 = 1e6;
            }
            if k > 1500 {
                m.v_mps = f64::NAN;
            }
            if let Some(o) = obs.step(&m) {
                outs.push(o);
            }
        }
        obs.finish(&mut |o| outs.push(o));
        assert_eq!(outs.len(), 2000);
        assert!(outs.iter().all(|o| o.z_r_hat_m.is_finite()));
        let h = obs.health();
        assert!(h.missing_samples > 500, "{h:?}");
        assert!(h.resets >= 1, "{h:?}");
    }

    #[test]
    fn missing_rows_are_counted_predicted_through_when_few_and_restart_the_state_when_many() {
        let drive = simulated("urban", 4);
        let road_errors = |skip: &dyn Fn(usize) -> bool| {
            let samples: Vec<_> = (0..drive.len())
                .filter(|k| !skip(*k))
                .map(|k| &drive[k])
                .collect();
            // The gaps' handling alone, as its figures were measured (a reset also restarts
            // the offsets' covariance).
            let settings = KalmanSettings {
                sensor_offsets: SensorOffsetModel::NONE,
                ..KalmanSettings::default()
            };
            let mut obs = KalmanObserver::new(&sedan(), &settings).unwrap();
            let mut outs = Vec::new();
            for s in &samples {
                if let Some(o) = obs.step(&s.m) {
                    outs.push(o);
                }
            }
            obs.finish(&mut |o| outs.push(o));
            assert_eq!(outs.len(), samples.len(), "one output per sample in");
            assert!(outs.iter().all(|o| o.z_r_hat_m.is_finite()));
            let errors: Vec<f64> = outs
                .iter()
                .zip(&samples)
                .map(|(o, s)| (o.z_r_hat_m - s.z_r_true_m.unwrap()).abs())
                .collect();
            (errors, obs.health())
        };
        let (base, h) = road_errors(&|_| false);
        assert_eq!((h.missing_samples, h.resets), (0, 0), "{h:?}");
        // One row missing at 20 s, three at 40 s, two seconds at 60 s.
        let (_, h) = road_errors(&|k| {
            [4000, 8000, 8001, 8002].contains(&k) || (12_000..12_400).contains(&k)
        });
        assert_eq!(h.missing_samples, 404, "{h:?}");
        assert_eq!(h.resets, 2, "the two longer gaps restart the state: {h:?}");
        // A single missing row, predicted through, leaves the road as good as without it
        // (stepped over as if it had not been missing: 1.8 × the error summed over these).
        let worst =
            |e: &[f64], from: usize| e[from..from + 4000].iter().copied().fold(0.0, f64::max);
        let (mut with_gap, mut without) = (0.0, 0.0);
        for at in (5000..55_000).step_by(5000) {
            let (errors, h) = road_errors(&|k| k == at);
            assert_eq!((h.missing_samples, h.resets), (1, 0), "{h:?}");
            with_gap += worst(&errors, at);
            without += worst(&base, at + 1);
        }
        assert!(
            with_gap <= 1.15 * without,
            "worst road errors after the gaps sum to {with_gap} m, {without} m without them"
        );
    }

    /// A noisy simulated drive from the crate's own simulator (independent of this module).
    fn simulated(scenario: &str, seed: u64) -> Vec<crate::drive::DriveSample> {
        let v = VehicleConfig::preset("sedan").unwrap();
        let spec = crate::sim::scenario::build_scenario(scenario, &v, seed).unwrap();
        let opts =
            crate::sim::quarter_car::SimulationOptions::noisy(SensorNoise::REALISTIC, seed + 100);
        crate::sim::quarter_car::simulate(&spec, &v.quarter_car, &opts, None)
            .unwrap()
            .samples
    }

    #[test]
    fn the_alignment_state_follows_the_accelerations_of_crests_and_sags() {
        // A class-B road over grades of ±8 % joined by 12 m/% vertical curves, at 8–20 m/s:
        // the alignment's vertical acceleration (v²κ on the curves, v̇·G on the grades) is the
        // second time-derivative of the hills' heights along the drive. With the state on, its
        // estimate follows that; off, it stays at zero.
        use crate::iso8608::IsoClass;
        use crate::sim::quarter_car::{
            DampingSchedule, DriveSimulator, SimulationOptions, collect,
        };
        use crate::sim::road_ifft::{Hills, RoughDrive, RoughRoad, RoughRoadSpec, Stretch};
        use crate::sim::speed::SpeedProfile;
        let v = sedan();
        let stretch = Stretch {
            class: IsoClass::B,
            length_m: 3000.0,
            gd_n0_m3: IsoClass::B.gd_geometric_mean_m3(),
            waviness: 2.0,
        };
        let mut spec = RoughRoadSpec::new(9, vec![stretch]);
        let level = RoughRoad::build(&spec).unwrap();
        spec.hills = Some(Hills {
            max_grade: 0.08,
            tangent_m: (100.0, 400.0),
            curve_m_per_pct: 12.0,
        });
        let road = RoughRoad::build(&spec).unwrap();
        let speed = SpeedProfile::new(vec![(0.0, 8.0), (60.0, 20.0), (100.0, 12.0), (150.0, 16.0)])
            .unwrap();
        let drive = RoughDrive { road, speed };
        let damping = DampingSchedule::constant(v.quarter_car.c_nominal_ns_per_m).unwrap();
        let opts = SimulationOptions::noisy(SensorNoise::REALISTIC, 19);
        let sim = DriveSimulator::from_road(drive.clone(), damping, 150.0, &v.quarter_car, &opts)
            .unwrap();
        let samples = collect(sim, None).unwrap().samples;
        let dt = 0.005;
        let alignment_height = |t: f64| {
            let x = drive.distance_at(t);
            drive.road.height_at(x) - level.height_at(x)
        };
        let run = |sd: f64| -> Vec<f64> {
            let settings = KalmanSettings {
                alignment_accel_sd_mps2: sd,
                ..KalmanSettings::default()
            };
            let mut obs = KalmanObserver::new(&v, &settings).unwrap();
            samples
                .iter()
                .map(|s| {
                    obs.step(&s.m);
                    obs.state()[ALIGNMENT_ACC]
                })
                .collect()
        };
        let (on, off) = (run(0.03), run(0.0));
        assert!(off.iter().all(|a| *a == 0.0), "the state moved while off");
        // The true acceleration, from heights 1 s apart (the curves last seconds; the road's
        // own roughness is not in these heights).
        let h = 1.0;
        let (mut truth, mut estimate) = (Vec::new(), Vec::new());
        for (k, a) in on.iter().enumerate().skip((20.0 / dt) as usize) {
            let t = k as f64 * dt;
            if t + h > 150.0 {
                break;
            }
            let second = (alignment_height(t + h) - 2.0 * alignment_height(t)
                + alignment_height(t - h))
                / (h * h);
            truth.push(second);
            estimate.push(*a);
        }
        let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len() as f64;
        let var = |x: &[f64], m: f64| x.iter().map(|v| (v - m).powi(2)).sum::<f64>();
        // Correlation of the estimate `lag` samples later with the truth.
        let corr = |lag: usize| {
            let (t, e) = (&truth[..truth.len() - lag], &estimate[lag..]);
            let (mt, me) = (mean(t), mean(e));
            let cov: f64 = t.iter().zip(e).map(|(t, e)| (t - mt) * (e - me)).sum();
            cov / (var(t, mt) * var(e, me)).sqrt()
        };
        let spread = (var(&truth, mean(&truth)) / truth.len() as f64).sqrt();
        assert!(spread > 0.05, "the drive's curves give only {spread} m/s²");
        // The slow prior (10 s) follows a few seconds late: measured r 0.43 at once, 0.91 3 s
        // later, at about 60 % of the amplitude.
        assert!(corr(0) > 0.3, "r = {} at once", corr(0));
        let best = (0..=10)
            .map(|half_s| corr((half_s as f64 * 0.5 / dt) as usize))
            .fold(f64::NEG_INFINITY, f64::max);
        assert!(
            best > 0.8,
            "alignment estimate against the true acceleration: best r = {best}"
        );
    }

    #[test]
    fn fixed_lag_smoother_matches_a_batch_rts_smoother() {
        // Constant speed, and a gain table whose middle point is exactly that speed, so the
        // observer runs the very steady-state filter the reference below is built from.
        let mut v = sedan();
        let drive: Vec<_> = simulated("random-iso", 3).into_iter().take(1200).collect();
        let speed = drive[0].m.v_mps;
        v.noise = SensorNoise::REALISTIC;
        let lag = 100;
        let settings = KalmanSettings {
            smoother_lag_s: lag as f64 / 200.0,
            min_speed_mps: speed / 1.01,
            max_speed_mps: speed * 1.01,
            speed_grid_points: 3,
            // The batch smoother's model has no offsets: the channels as they are.
            sensor_offsets: SensorOffsetModel::NONE,
            ..KalmanSettings::default()
        };
        let mut obs = KalmanObserver::new(&v, &settings).unwrap();
        let mut out = Vec::new();
        for s in &drive {
            assert_eq!(s.m.v_mps, speed);
            if let Some(o) = obs.step(&s.m) {
                out.push(o.z_r_hat_m);
            }
        }
        obs.finish(&mut |o| out.push(o.z_r_hat_m));
        assert_eq!(out.len(), drive.len());

        // Reference: forward steady-state filter, then Rauch–Tung–Striebel backwards with
        // C = P⁺ Φᵀ (P⁻)⁻¹, over the whole record.
        let floor = settings.noise_floor;
        let noise = SensorNoise {
            pos_m: v.noise.pos_m.max(floor.pos_m),
            acc_mps2: v.noise.acc_mps2.max(floor.acc_mps2),
            force_n: v.noise.force_n.max(floor.force_n),
        };
        let m = DiscreteModel::new(
            &v.quarter_car,
            &noise,
            &settings.sensor_offsets,
            &prior(),
            speed,
            0.005,
        );
        let p = solve_filter_dare(&m.phi, &m.h, &m.q, &m.r).unwrap();
        let s_inv = (m.h * p * m.h.transpose() + m.r).try_inverse().unwrap();
        let k = p * m.h.transpose() * s_inv;
        let p_post = (Mat5::identity() - k * m.h) * p;
        // Cᵀ = (P⁻)⁻¹ Φ P⁺ by an LU solve (P⁻ is symmetric), over the car's and the road's
        // states: the offsets are held at zero (no variance), so they are not smoothed.
        const CAR_AND_ROAD: usize = ROAD_HI_INT + 1;
        let block = |x: &Mat5| {
            x.fixed_view::<CAR_AND_ROAD, CAR_AND_ROAD>(0, 0)
                .into_owned()
        };
        let c_block = block(&p)
            .lu()
            .solve(&(block(&m.phi) * block(&p_post)))
            .unwrap()
            .transpose();
        let mut c = Mat5::zeros();
        c.fixed_view_mut::<CAR_AND_ROAD, CAR_AND_ROAD>(0, 0)
            .copy_from(&c_block);
        let mut x_post = Vec5::zeros();
        x_post[0] = drive[0].m.z_def_m;
        let mut f_prev = drive[0].m.f_damper_n;
        let (mut priors, mut posts) = (Vec::new(), Vec::new());
        for s in &drive {
            let f = s.m.f_damper_n;
            let x_prior = m.phi * x_post + m.gamma0 * f_prev + m.gamma1 * f;
            let y = Vec3::new(s.m.zdd_s_mps2, s.m.zdd_us_mps2, s.m.z_def_m);
            x_post = x_prior + k * (y - m.h * x_prior - m.d * f);
            priors.push(x_prior);
            posts.push(x_post);
            f_prev = f;
        }
        let n = drive.len();
        let road = |x: &Vec5| x[ROAD_LO] + x[ROAD_HI];
        let truth_rms = (drive
            .iter()
            .map(|s| s.z_r_true_m.unwrap().powi(2))
            .sum::<f64>()
            / n as f64)
            .sqrt();
        // The fixed-lag estimate of sample j uses the data up to j + lag: it must equal the
        // batch smoother run over exactly that record.
        let mut worst = 0.0f64;
        for j in 0..n - lag {
            let mut sm = posts[j + lag];
            for i in (j..j + lag).rev() {
                sm = posts[i] + c * (sm - priors[i + 1]);
            }
            worst = worst.max((out[j] - road(&sm)).abs());
        }
        assert!(
            worst < 1e-4 * truth_rms,
            "worst difference {worst} vs rms {truth_rms}"
        );
    }

    fn replay(drive: &[crate::drive::DriveSample], settings: &KalmanSettings) -> Vec<Estimate> {
        use crate::classify::spatial_classifier::{SpatialClassifier, SpatialClassifierSettings};
        let mut v = sedan();
        v.noise = SensorNoise::REALISTIC;
        let obs = KalmanObserver::new(&v, settings).unwrap();
        let cls = SpatialClassifier::new(&SpatialClassifierSettings::default(), 200.0).unwrap();
        let mut pipe = crate::pipeline::Pipeline::new(Box::new(obs), Box::new(cls));
        let mut out = Vec::new();
        for s in drive {
            if let Some(e) = pipe.push(&s.m) {
                out.push(e);
            }
        }
        pipe.finish(&mut |e| out.push(e));
        out
    }

    use crate::metrics::overall_accuracy as accuracy;

    #[test]
    fn two_class_drive_at_changing_speed_is_classified_end_to_end() {
        // A for 15 s, then D, 30 → 80 km/h (the paper's speed-step test), with sensor noise.
        let drive = simulated("speed-step", 9);
        let out = replay(&drive, &KalmanSettings::default());
        assert_eq!(out.len(), drive.len());
        let acc = accuracy(&drive, &out);
        assert!(acc >= 0.9, "accuracy {acc}");
    }

    #[test]
    fn replaying_a_drive_twice_is_bit_identical() {
        let drive: Vec<_> = simulated("urban", 4).into_iter().take(8000).collect();
        let a = replay(&drive, &KalmanSettings::default());
        let b = replay(&drive, &KalmanSettings::default());
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.road.z_r_hat_m.to_bits(), y.road.z_r_hat_m.to_bits());
            assert_eq!(
                x.roughness.gd_n0_m3.to_bits(),
                y.roughness.gd_n0_m3.to_bits()
            );
            assert_eq!(x.roughness.class, y.roughness.class);
            assert_eq!(x.m_s_kg.to_bits(), y.m_s_kg.to_bits());
        }
    }

    /// A drive of the sedan with its sprung mass scaled by `factor`, from the crate's
    /// simulator (the observer is built with the calibrated, unscaled car).
    fn loaded(scenario: &str, seed: u64, factor: f64) -> Vec<crate::drive::DriveSample> {
        let v = VehicleConfig::preset("sedan").unwrap();
        let spec = crate::sim::scenario::build_scenario(scenario, &v, seed).unwrap();
        let mut truth = v.quarter_car.clone();
        truth.m_s_kg *= factor;
        let opts =
            crate::sim::quarter_car::SimulationOptions::noisy(SensorNoise::REALISTIC, seed + 100);
        crate::sim::quarter_car::simulate(&spec, &truth, &opts, None)
            .unwrap()
            .samples
    }

    #[test]
    fn sprung_mass_tracks_a_30_percent_payload() {
        let drive = loaded("urban", 2, 1.3);
        let m_true = 1.3 * sedan().quarter_car.m_s_kg;
        let out = replay(&drive, &KalmanSettings::default());
        // Rate limit 5 %/s: 30 % takes ≥ 6 s; on this drive it is in within 20 s.
        let late: Vec<f64> = out
            .iter()
            .filter(|e| e.t_s > 20.0)
            .map(|e| e.m_s_kg / m_true - 1.0)
            .collect();
        assert!(late.len() > 10_000);
        let worst = late.iter().fold(0.0f64, |a, x| a.max(x.abs()));
        assert!(
            worst < 0.03,
            "m_s off by up to {:.2} % after 20 s",
            100.0 * worst
        );
        // Without adaptation the model keeps the calibrated mass.
        let mut fixed = KalmanSettings::default();
        fixed.mass_adaptation.enabled = false;
        let off = replay(&drive, &fixed);
        assert!(off.iter().all(|e| e.m_s_kg == sedan().quarter_car.m_s_kg));
    }

    #[test]
    fn a_loaded_car_read_through_offset_sensors_is_classified_as_through_clean_ones() {
        let clean = loaded("urban", 2, 1.3);
        let v = sedan();
        // A ride-height sensor zeroed 1.5 cm off, the payload's sag, a biased wheel
        // accelerometer and load cell (a biased body accelerometer keeps the class but not the
        // profile's level: see the module docs).
        let sag = 0.3 * v.quarter_car.m_s_kg * 9.806_65 / v.quarter_car.k_s_n_per_m;
        let mut offset = clean.clone();
        for s in &mut offset {
            s.m.z_def_m += 0.015 - sag;
            s.m.zdd_us_mps2 -= 0.15;
            s.m.f_damper_n += 25.0;
        }
        let settings = KalmanSettings::default();
        let (clean_estimates, offset_estimates) =
            (replay(&clean, &settings), replay(&offset, &settings));
        let reference = accuracy(&clean, &clean_estimates);
        let through_offsets = accuracy(&offset, &offset_estimates);
        assert!(reference > 0.9, "clean sensors: {reference}");
        assert!(
            (through_offsets - reference).abs() < 0.002,
            "offset sensors {through_offsets} against clean {reference}"
        );
        // The road keeps its level: the profile, not only the class, is the clean one's once
        // the offsets are learnt, and near the road from the start.
        let level = road_level_error(&clean, &offset_estimates, 10.0);
        let clean_level = road_level_error(&clean, &clean_estimates, 10.0);
        assert!(
            level < 0.05 && level < 1.2 * clean_level,
            "road through offsets off by {level} m rms (clean {clean_level} m)"
        );
        let from_start = road_level_error(&clean, &offset_estimates, 0.0);
        assert!(
            from_start < 0.1,
            "road off by {from_start} m rms from the start"
        );
        // Read as they are, the same channels cost the class and the road floats.
        let as_read = KalmanSettings {
            sensor_offsets: SensorOffsetModel::NONE,
            ..settings
        };
        let raw_estimates = replay(&offset, &as_read);
        let raw = accuracy(&offset, &raw_estimates);
        assert!(
            raw < reference - 0.05,
            "offsets left in: {raw} against clean {reference}"
        );
        let raw_level = road_level_error(&clean, &raw_estimates, 10.0);
        assert!(
            raw_level > 10.0 * level,
            "offsets left in: road off by {raw_level} m rms"
        );
    }

    /// RMS of the road estimate's error from `after_s` on, m (finite estimates only).
    fn road_level_error(
        drive: &[crate::drive::DriveSample],
        estimates: &[Estimate],
        after_s: f64,
    ) -> f64 {
        let errors: Vec<f64> = drive
            .iter()
            .zip(estimates)
            .filter(|(s, e)| s.m.t_s >= after_s && e.road.z_r_hat_m.is_finite())
            .map(|(s, e)| e.road.z_r_hat_m - s.z_r_true_m.unwrap())
            .collect();
        (errors.iter().map(|e| e * e).sum::<f64>() / errors.len().max(1) as f64).sqrt()
    }

    #[test]
    fn a_body_accelerometer_bias_is_read_off_a_stop_and_the_level_comes_back() {
        let clean = simulated("urban", 3);
        let stop_end = clean
            .iter()
            .filter(|s| s.m.v_mps < 0.02)
            .map(|s| s.m.t_s)
            .fold(f64::NAN, f64::max);
        assert!(stop_end.is_finite(), "the urban drive has a stop");
        let bias = 0.1;
        let mut biased = clean.clone();
        for s in &mut biased {
            s.m.zdd_s_mps2 += bias;
        }
        // A broken reading in the middle of the stop is not part of the mean.
        let in_stop = biased
            .iter()
            .position(|s| s.m.t_s > stop_end - 1.0)
            .unwrap();
        biased[in_stop].m.zdd_s_mps2 = 1e300;
        let mut v = sedan();
        v.noise = SensorNoise::REALISTIC;
        let read = |drive: &[crate::drive::DriveSample], settings: &KalmanSettings| {
            let mut obs = KalmanObserver::new(&v, settings).unwrap();
            let mut road = Vec::new();
            for s in drive {
                road.extend(obs.step(&s.m).map(|o| o.z_r_hat_m));
            }
            obs.finish(&mut |o| road.push(o.z_r_hat_m));
            (obs.body_accel_bias_mps2().unwrap(), road)
        };
        let level_error = |road: &[f64], after_s: f64| {
            let e: Vec<f64> = clean
                .iter()
                .zip(road)
                .filter(|(s, r)| s.m.t_s >= after_s && r.is_finite())
                .map(|(s, r)| r - s.z_r_true_m.unwrap())
                .collect();
            (e.iter().map(|x| x * x).sum::<f64>() / e.len().max(1) as f64).sqrt()
        };
        let settings = KalmanSettings::default();
        // A sensor without a bias: nothing is taken off it.
        let (found_clean, clean_road) = read(&clean, &settings);
        assert_eq!(found_clean, 0.0, "no bias, yet {found_clean} taken off");
        let (found, road) = read(&biased, &settings);
        assert!(
            (found - bias).abs() < 0.005,
            "bias {bias} m/s² read off the stop as {found}"
        );
        // Some way after the stop the road's level is back near the clean sensor's. Not to it:
        // a mean over the 3 s the body stands still is good to about 1e-3 m/s², and the level
        // is that sensitive (see the module docs).
        let after = stop_end + 40.0;
        let (level, clean_level) = (level_error(&road, after), level_error(&clean_road, after));
        assert!(
            level < 4.0 * clean_level,
            "road off by {level} m rms after the stop (clean {clean_level} m)"
        );
        // Without the stops, the bias floats the level for good.
        let off = KalmanSettings {
            sensor_offsets: SensorOffsetModel {
                standstill_below_mps: 0.0,
                ..settings.sensor_offsets
            },
            ..settings.clone()
        };
        let (none, floated) = read(&biased, &off);
        assert_eq!(none, 0.0);
        let floated = level_error(&floated, after);
        assert!(
            floated > 10.0 * level,
            "without the stops the road is off by {floated} m rms (with them {level} m)"
        );
    }

    /// The urban drive at seed 3, its body accelerometer `bias` m/s² off, with the speed
    /// channel reading 0 over `rows` samples from a third of the way into its driving (a sensor
    /// that drops to zero instead of to nothing); and where that starts.
    fn speed_zeroed_while_driving(
        bias: f64,
        rows: usize,
    ) -> (Vec<crate::drive::DriveSample>, usize) {
        let mut drive = simulated("urban", 3);
        let moving: Vec<usize> = (0..drive.len())
            .filter(|&i| drive[i].m.v_mps > 5.0)
            .collect();
        let from = moving[moving.len() / 3];
        for s in &mut drive {
            s.m.zdd_s_mps2 += bias;
        }
        for s in &mut drive[from..from + rows] {
            s.m.v_mps = 0.0;
        }
        (drive, from)
    }

    /// The sedan's observer with realistic sensor noise, default settings.
    fn noisy_sedan_observer() -> KalmanObserver {
        let mut v = sedan();
        v.noise = SensorNoise::REALISTIC;
        KalmanObserver::new(&v, &KalmanSettings::default()).unwrap()
    }

    #[test]
    fn a_speed_channel_reading_zero_while_the_car_moves_is_no_stop() {
        // The speed reads 0 for 8 s of driving: the body moves all the while, so its mean there
        // is no bias.
        let (drive, from) = speed_zeroed_while_driving(0.0, 1600);
        let mut obs = noisy_sedan_observer();
        let mut taken = 0.0f64;
        for s in &drive[..from + 1600] {
            obs.step(&s.m);
            taken = taken.max(obs.body_accel_bias_mps2().unwrap().abs());
        }
        assert_eq!(taken, 0.0, "{taken} m/s² taken off a sensor without a bias");
        // The real stop after it still reads a real bias.
        let (biased, _) = speed_zeroed_while_driving(0.1, 1600);
        let mut obs = noisy_sedan_observer();
        for s in &biased {
            obs.step(&s.m);
        }
        let found = obs.body_accel_bias_mps2().unwrap();
        assert!((found - 0.1).abs() < 0.005, "0.1 m/s² read as {found}");
        assert_eq!(
            obs.health().moving_stops,
            1,
            "the stop that was none is counted"
        );
    }

    #[test]
    fn a_zero_speed_too_short_to_tell_is_not_counted_as_a_moving_stop() {
        // 2.5 s of zero speed while driving: 0.5 s after the settling, less than the 2 s a stop
        // needs to count. Too little to blame the speed sensor, and nothing taken off.
        let (drive, from) = speed_zeroed_while_driving(0.0, 500);
        let mut obs = noisy_sedan_observer();
        for s in &drive[..from + 600] {
            obs.step(&s.m);
        }
        assert_eq!(obs.health().moving_stops, 0);
        assert_eq!(obs.body_accel_bias_mps2(), Some(0.0));
    }

    #[test]
    fn sensor_offsets_are_found_within_seconds_and_held() {
        let v = sedan();
        let mut drive = simulated("urban", 3);
        // The wheel accelerometer's and the deflection's offsets, and a load cell's, which
        // the model reads as the deflection's: δ = 0.037 − 25 N / k_s.
        let (b_us, z_def, force) = (-0.15, 0.037, 25.0);
        for s in &mut drive {
            s.m.zdd_us_mps2 += b_us;
            s.m.z_def_m += z_def;
            s.m.f_damper_n += force;
        }
        let delta = z_def + force / v.quarter_car.k_s_n_per_m;
        let settings = KalmanSettings {
            sensor_offsets: SensorOffsetModel::default(),
            ..fixed_mass()
        };
        let mut obs = KalmanObserver::new(&v, &settings).unwrap();
        let found_at = |obs: &KalmanObserver| {
            let x = obs.state();
            [x[OFFSET_ZDD_US], x[OFFSET_Z_DEF]]
        };
        let mut at_5_s = [0.0; 2];
        for (k, s) in drive.iter().enumerate() {
            obs.step(&s.m);
            if k == 5 * 200 {
                at_5_s = found_at(&obs);
            }
        }
        let at_end = found_at(&obs);
        // The deflection's offset is read off the body's balance; the wheel accelerometer's
        // only as the whole car's level (a tyre deflection of micrometres), so it is merely
        // kept from floating it.
        for (found, when) in [(at_5_s, "5 s"), (at_end, "the end")] {
            assert!(
                (found[1] - delta).abs() < 5e-4,
                "δ {delta} at {when}: {found:?}"
            );
            assert!(found[0].abs() < 0.5, "b_us at {when}: {found:?}");
        }
    }

    #[test]
    fn adapted_model_matches_a_model_built_at_the_true_mass() {
        // Φ interpolated bilinearly in (log v, 1/m_s) against the exact discretisation.
        let v = sedan();
        let obs = KalmanObserver::new(&v, &KalmanSettings::default()).unwrap();
        let t = obs.design.mass.as_ref().unwrap();
        let road = RoadPrior::from_settings(&KalmanSettings::default(), 1.0);
        let mut worst = 0.0f64;
        for factor in [0.73, 0.9, 1.13, 1.27, 1.41, 1.58] {
            let m = factor * v.quarter_car.m_s_kg;
            let cell = mass_cell(&obs.design, m);
            for speed in [1.3, 7.7, 33.0] {
                let (gi, w) = obs.design.locate(speed);
                let n = t.n;
                let at = |i: usize| {
                    t.phi[i * n + cell.j] * (1.0 - cell.u) + t.phi[i * n + cell.j + 1] * cell.u
                };
                let phi = at(gi) * (1.0 - w) + at(gi + 1) * w;
                // Reference at the grid speed's exact value (speed interpolation is the
                // design's own, unchanged approximation).
                let vg = obs.design.speeds.point(gi);
                let (phi_ref, g0, g1) = transition_at_mass(&v.quarter_car, &road, m, vg, 0.005);
                let phi_g = at(gi);
                let rel = (phi_g - phi_ref).norm() / (phi_ref - Mat5::identity()).norm();
                worst = worst.max(rel);
                assert!(phi.iter().all(|x| x.is_finite()));
                let rg = ((cell.gamma0 - g0).norm() + (cell.gamma1 - g1).norm())
                    / (g0.norm() + g1.norm());
                assert!(rg < 2e-3, "×{factor}: Γ off by {rg}");
            }
        }
        assert!(worst < 2e-3, "Φ off by {worst} of its step");
    }

    #[test]
    fn garbage_force_keeps_the_mass_in_bounds_and_counts_resets() {
        let drive = loaded("random-iso", 4, 1.0);
        let v = sedan();
        let s = KalmanSettings::default();
        let m0 = v.quarter_car.m_s_kg;
        let (lo, hi) = (
            s.mass_adaptation.min_ratio * m0,
            s.mass_adaptation.max_ratio * m0,
        );
        let mut obs = KalmanObserver::new(&v, &s).unwrap();
        for d in drive.iter().take(16_000) {
            let mut m = d.m;
            m.f_damper_n *= 10.0;
            let o = obs.step(&m);
            assert!(o.is_none_or(|o| o.z_r_hat_m.is_finite()));
            let ms = obs.sprung_mass();
            assert!(ms >= lo && ms <= hi, "m_s {ms} outside {lo}..{hi}");
        }
        assert!(obs.health().adaptation_resets >= 1, "{:?}", obs.health());
    }

    #[test]
    fn builds_for_every_preset_even_without_sensor_noise() {
        for name in crate::vehicle::PRESET_NAMES {
            let v = VehicleConfig::preset(name).unwrap();
            assert_eq!(v.noise, SensorNoise::NONE);
            for lag in [0.0, 0.05, 0.5] {
                let s = KalmanSettings {
                    smoother_lag_s: lag,
                    ..KalmanSettings::default()
                };
                if let Err(e) = KalmanObserver::new(&v, &s) {
                    panic!("{name} lag {lag}: {e}");
                }
            }
        }
    }

    #[test]
    fn builds_at_the_top_sample_rate_without_sensor_noise() {
        // 1 kHz with only the noise floors is the stiffest case (in absolute heights the
        // doubling stalled on rounding there).
        let mut v = VehicleConfig::preset("sedan").unwrap();
        v.sample_rate_hz = 1000.0;
        if let Err(e) = KalmanObserver::new(&v, &KalmanSettings::default()) {
            panic!("1 kHz: {e}");
        }
    }

    #[test]
    fn the_1khz_solutions_are_stabilising_at_every_grid_speed() {
        // Quiet sensors at 1 kHz: in absolute heights the solutions came out with residuals of
        // 1e-6, indefinite P and closed loops growing at some speeds.
        let v = sedan();
        let s = KalmanSettings::default();
        let road = RoadPrior::from_settings(&s, v.road_scale);
        let speeds = LogGrid::new(s.min_speed_mps, s.max_speed_mps, s.speed_grid_points);
        for i in 0..s.speed_grid_points {
            let speed = speeds.point(i);
            let m = DiscreteModel::new(
                &v.quarter_car,
                &s.noise_floor,
                &s.sensor_offsets,
                &road,
                speed,
                1e-3,
            );
            let (p, k, _) = steady_state(&m).unwrap();
            let residual = dare_residual(&m.phi, &m.h, &m.q, &m.r, &p).unwrap();
            assert!(residual < 1e-9, "{speed} m/s: residual {residual:e}");
            let eig = p.symmetric_eigenvalues();
            assert!(
                eig.min() > -1e-12 * eig.max(),
                "{speed} m/s: P eigenvalues {eig:?}"
            );
            let closed = m.phi * (Mat5::identity() - k * m.h);
            let radius = closed
                .complex_eigenvalues()
                .iter()
                .map(|c| c.norm())
                .fold(0.0, f64::max);
            assert!(
                radius < 1.0,
                "{speed} m/s: closed-loop radius 1 + {:e}",
                radius - 1.0
            );
        }
    }

    /// A store in memory that counts what it was asked.
    #[derive(Default)]
    struct MemoryStore {
        kept: std::sync::Mutex<std::collections::HashMap<u64, Vec<f64>>>,
        loads: std::sync::atomic::AtomicUsize,
        saves: std::sync::atomic::AtomicUsize,
    }

    impl SolutionStore for MemoryStore {
        fn load(&self, key: u64, len: usize) -> Option<Vec<f64>> {
            self.loads
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            let kept = self.kept.lock().unwrap();
            kept.get(&key).filter(|v| v.len() == len).cloned()
        }
        fn save(&self, key: u64, values: &[f64]) {
            self.saves
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            self.kept.lock().unwrap().insert(key, values.to_vec());
        }
    }

    #[test]
    fn a_stored_design_is_the_solved_one_to_the_bit_and_a_changed_input_misses() {
        use std::sync::atomic::Ordering::Relaxed;
        let v = sedan();
        let st = KalmanSettings::default();
        let store = MemoryStore::default();
        let solved = KalmanDesign::new(&v, &st).unwrap();
        let first = KalmanDesign::with_store(&v, &st, Some(&store)).unwrap();
        assert_eq!(
            (store.loads.load(Relaxed), store.saves.load(Relaxed)),
            (1, 1)
        );
        let read = KalmanDesign::with_store(&v, &st, Some(&store)).unwrap();
        assert_eq!(
            (store.loads.load(Relaxed), store.saves.load(Relaxed)),
            (2, 1)
        );
        for d in [&first, &read] {
            for speed in [0.5, 3.0, 13.9, 33.3, 60.0] {
                assert_eq!(d.gain_at(speed), solved.gain_at(speed), "{speed} m/s");
            }
            assert_eq!(d.smoother, solved.smoother);
        }
        // Another noise level is another model: solved and kept beside the first.
        let mut noisier = v.clone();
        noisier.noise.acc_mps2 *= 2.0;
        KalmanDesign::with_store(&noisier, &st, Some(&store)).unwrap();
        assert_eq!(store.saves.load(Relaxed), 2);
        assert_eq!(store.kept.lock().unwrap().len(), 2);
        // Values that are not a solution's (wrong count, not finite) are not used.
        for bad in [vec![1.0; 3], vec![f64::NAN; 25 * st.speed_grid_points]] {
            let keys: Vec<u64> = store.kept.lock().unwrap().keys().copied().collect();
            for k in keys {
                store.kept.lock().unwrap().insert(k, bad.clone());
            }
            let again = KalmanDesign::with_store(&v, &st, Some(&store)).unwrap();
            assert_eq!(again.gain_at(13.9), solved.gain_at(13.9));
        }
    }
}
