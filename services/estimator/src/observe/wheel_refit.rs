//! Online re-identification of the wheel: the unsprung mass m_us and the tyre stiffness k_t
//! from the drive itself, without road truth, swapped into the Kalman observer while it runs.
//!
//! # Why
//! The calibration drive fixes m_us and k_t to within its statistical error (150 s of driving:
//! a few to about 12 %, [`crate::identify::self_calib`]), and the tyre's stiffness moves with its
//! pressure (±15 %) between calibration and drive. Both move the road estimate near and above
//! the wheel hop, which tilts the fitted waviness and, through the lever arm from the band's
//! information to n0, Gd(n0). The drive itself is more driving of the same car: the same
//! identification on its last few minutes tracks a changed tyre and averages out the
//! calibration's error.
//!
//! # How
//! [`WheelRefitObserver`] wraps a [`KalmanObserver`]. It cuts the drive into consecutive blocks of
//! `window_s` of samples, each filled into one of two buffers allocated once. At the end of each
//! block it hands that buffer to a worker thread of its own and fills the other,
//! which runs the self-calibration ([`crate::identify::self_calibrate`], the whole of its checks
//! and refusals) on it and folds the result into what is known of the wheel:
//! - a refused block (too slow, too smooth, m_us or k_t not determined to
//!   `max_block_rel_std_err`, outside physical ranges) changes nothing and is counted, as is a
//!   block with a hole in its time column (the self-calibration assumes evenly spaced samples);
//! - otherwise a scalar Kalman filter per parameter on its logarithm: the prior is the
//!   calibrated value with `calibration_rel_std_err` (k_t widened by `k_t_change`, the tyre
//!   pressure's possible change since), each block a measurement with the standard error the
//!   self-calibration states and `block_bias` for what that error does not cover (the road's
//!   waviness), and k_t a random walk of `k_t_drift_per_hour`. Blocks do not overlap, so each
//!   is new information: one block alone (with errors of the calibration's size) moves the
//!   wheel only part of the way, a drive of many blocks pins it;
//! - the wheel in use then moves towards the filter's value by at most `max_step` (relative)
//!   per block, within [`min_ratio`, `max_ratio`] × the calibrated values;
//! - when m_us or k_t moved by at least `min_change`, the worker designs the observer for the
//!   new wheel ([`KalmanDesign::with_wheel`]; the Riccati solutions again, ≈ 10 ms).
//!
//! The result is taken `apply_after_s` of samples after the request, waiting for the worker if
//! it is not done: so the sample at which a new design takes over depends on the data only,
//! never on the machine's timing, and replays stay bit for bit the same. The swap keeps the
//! observer's state ([`KalmanObserver::replace_design`]). Between requests the per-sample work
//! is one copy of the measurement into the block's buffer; nothing on the per-sample path
//! allocates (the design replaced is handed to the worker to free).
//!
//! Measured (`docs/results.md`, "Online wheel refit"): on 900 s drives with the tyre ±15 % off
//! its calibration the median Gd(n0) error falls from 0.12–0.13 to 0.09 class (120 s blocks). With
//! 60 s blocks a 300 s drive holds four: the calibration's own error of 5–12 % in m_us and k_t
//! is corrected within the drive, which is worth +0.5–0.7 points on the suite's urban and
//! in-class drives.
//!
//! # Safeguards
//! A reset of the observer (divergence) within `divergence_window_s` after a refit took over
//! puts the calibrated design back and is counted ([`ObserverHealth::wheel_refit_resets`]).
//!
//! [`min_ratio`]: WheelRefitSettings::min_ratio
//! [`max_ratio`]: WheelRefitSettings::max_ratio

use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;

use crate::drive::{DriveSample, Measurement};
use crate::error::{Result, check_range, check_ratio_bounds};
use crate::identify::{ParamEstimate, SelfCalibSettings, self_calibrate};
use crate::observe::gap::GAP_PERIODS;
use crate::observe::kalman::{KalmanDesign, KalmanObserver};
use crate::pipeline::{ObserverHealth, RoadObserver, RoadOutput};

/// Settings of the online wheel re-identification, physical units.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WheelRefitSettings {
    /// Re-identify the wheel online (default true). False keeps the calibrated m_us and k_t.
    pub enabled: bool,
    /// Length of each block identified, s of samples (default 60, the shortest the
    /// self-calibration takes). Its standard errors fall as 1/√duration, but the filter pools
    /// the blocks, so shorter blocks lose nothing in the end and correct the calibration's
    /// error sooner: with 60 s against 120 s (and `max_block_rel_std_err` 0.12 against 0.08)
    /// the realworld_suite example (docs/results.md) read urban +0.66, in-class +0.45, sensor
    /// offsets +0.67 points and the tyre ±15 % conditions' median Gd(n0) error 0.094–0.098 →
    /// 0.087; highway −0.24, towards what the true wheel gives there.
    pub window_s: f64,
    /// A block's refit takes over this long after the block ends, s of samples (default 2: the
    /// worker needs tens of milliseconds; the observer waits for it if it is not done by then).
    pub apply_after_s: f64,
    /// Relative standard error of the calibrated m_us and k_t, the filter's prior (default
    /// 0.08, the self-calibration's typical one on a 150 s drive).
    pub calibration_rel_std_err: f64,
    /// Relative standard deviation of k_t's change since the calibration (tyre pressure),
    /// added to the prior's (default 0.1; m_us does not change).
    pub k_t_change: f64,
    /// Relative random walk of k_t while driving, per hour (default 0.1: tyres warm up).
    pub k_t_drift_per_hour: f64,
    /// Relative error of a block's m_us and k_t beyond its stated standard error, from the
    /// road's waviness (the self-calibration's known bias), added in quadrature (default 0.08).
    pub block_bias: f64,
    /// Largest relative standard error of a block's m_us and k_t for it to count (default
    /// 0.12: the bar of 0.08 set for 120 s blocks, × √2 for blocks half as long, so that the
    /// same quality of driving passes; the self-calibration's own limit, 0.25, is for whole
    /// calibration drives, whose wheel this refit corrects: 120 s blocks of stop-and-go driving accepted at 12–15 % read k_t
    /// 20–34 % low where it was 15 % high).
    pub max_block_rel_std_err: f64,
    /// Largest move of m_us and of k_t per refit, relative to the value in use (default 0.1).
    pub max_step: f64,
    /// Smallest move of m_us or k_t, relative, that designs the observer anew (default 0.03:
    /// below it the road estimate changes by less than the refits' own scatter).
    pub min_change: f64,
    /// Lower bound of m_us and of k_t, × the calibrated value (default 0.7).
    pub min_ratio: f64,
    /// Upper bound of m_us and of k_t, × the calibrated value (default 1.4: a 15 % softer or
    /// harder tyre on a calibration up to 20 % off).
    pub max_ratio: f64,
    /// An observer reset this soon after a refit took over restores the calibrated wheel, s
    /// (default 10).
    pub divergence_window_s: f64,
}

impl Default for WheelRefitSettings {
    fn default() -> Self {
        WheelRefitSettings {
            enabled: true,
            window_s: 60.0,
            apply_after_s: 2.0,
            calibration_rel_std_err: 0.08,
            k_t_change: 0.1,
            k_t_drift_per_hour: 0.1,
            block_bias: 0.08,
            max_block_rel_std_err: 0.12,
            max_step: 0.1,
            min_change: 0.03,
            min_ratio: 0.7,
            max_ratio: 1.4,
            divergence_window_s: 10.0,
        }
    }
}

impl WheelRefitSettings {
    /// Checks every setting, naming the first bad one.
    pub fn validate(&self) -> Result<()> {
        check_range(
            "wheel_refit.window_s",
            self.window_s,
            60.0,
            3600.0,
            "60 .. 3600 s (the self-calibration needs 60 s of driving)",
        )?;
        check_range(
            "wheel_refit.apply_after_s",
            self.apply_after_s,
            0.0,
            self.window_s,
            "0 .. window_s",
        )?;
        check_range(
            "wheel_refit.calibration_rel_std_err",
            self.calibration_rel_std_err,
            1e-3,
            1.0,
            "0.001 .. 1",
        )?;
        check_range(
            "wheel_refit.k_t_change",
            self.k_t_change,
            0.0,
            1.0,
            "0 .. 1",
        )?;
        check_range(
            "wheel_refit.k_t_drift_per_hour",
            self.k_t_drift_per_hour,
            0.0,
            1.0,
            "0 .. 1",
        )?;
        check_range(
            "wheel_refit.block_bias",
            self.block_bias,
            0.0,
            1.0,
            "0 .. 1",
        )?;
        check_range("wheel_refit.max_step", self.max_step, 0.0, 1.0, "0 .. 1")?;
        check_range(
            "wheel_refit.min_change",
            self.min_change,
            0.0,
            1.0,
            "0 .. 1",
        )?;
        check_ratio_bounds(
            ("wheel_refit.min_ratio", self.min_ratio),
            ("wheel_refit.max_ratio", self.max_ratio),
        )?;
        check_range(
            "wheel_refit.divergence_window_s",
            self.divergence_window_s,
            0.0,
            3600.0,
            "0 .. 3600 s",
        )?;
        Ok(())
    }
}

/// What is known of the wheel: per parameter the logarithm's mean and variance.
#[derive(Debug, Clone, Copy)]
struct Belief {
    log_m_us: (f64, f64),
    log_k_t: (f64, f64),
}

impl Belief {
    /// The prior: the calibrated wheel.
    fn prior((m_us, k_t): (f64, f64), settings: &WheelRefitSettings) -> Belief {
        let sd = settings.calibration_rel_std_err;
        Belief {
            log_m_us: (m_us.ln(), sd * sd),
            log_k_t: (k_t.ln(), sd * sd + settings.k_t_change.powi(2)),
        }
    }
}

/// One scalar Kalman update of `(mean, variance)` by the measurement `e` (its relative
/// standard error is the standard error of its logarithm), whose error also holds a bias of
/// relative size `bias` that its standard error does not cover.
fn update(belief: (f64, f64), e: &ParamEstimate, bias: f64) -> (f64, f64) {
    let (mean, var) = belief;
    let r = e.rel_std_err().max(1e-3).powi(2) + bias * bias;
    let gain = var / (var + r);
    (mean + gain * (e.value.ln() - mean), (1.0 - gain) * var)
}

/// What a refit came to.
enum Outcome {
    /// A new design for the wheel (its vehicle holds the new m_us and k_t).
    Redesigned(Arc<KalmanDesign>),
    /// The window identified the wheel within `min_change` of the one in use.
    Kept,
    /// The window did not identify the wheel (refused, or the design failed).
    Refused,
}

/// The worker's mailbox.
#[derive(Default)]
struct Mailbox {
    /// A block to identify, with the wheel in use (m_us, k_t) and what is known of it.
    job: Option<(Vec<DriveSample>, (f64, f64), Belief)>,
    /// The answer and what is known of the wheel now, with the block's buffer handed back.
    done: Option<(Outcome, Belief, Vec<DriveSample>)>,
    /// A design replaced on the observer's thread, freed here.
    retired: Option<Arc<KalmanDesign>>,
    quit: bool,
}

struct Shared {
    mailbox: Mutex<Mailbox>,
    wake: Condvar,
}

/// A [`KalmanObserver`] whose wheel (m_us, k_t) is re-identified from the drive while it runs
/// (see the module docs).
pub struct WheelRefitObserver {
    inner: KalmanObserver,
    settings: WheelRefitSettings,
    /// The calibrated design (restored after a divergence).
    calibrated: Arc<KalmanDesign>,
    /// The block being filled (capacity: one block), and the other buffer, at the worker from a
    /// block's end until its answer is taken and here until the next block's end.
    block: Vec<DriveSample>,
    spare: Vec<DriveSample>,
    /// Block length, samples.
    window: usize,
    /// Time of the last sample, and whether the current block has a hole in its time column
    /// (the self-calibration assumes evenly spaced samples: such a block is skipped).
    last_t_s: f64,
    block_has_gap: bool,
    sample_period_s: f64,
    /// Samples seen.
    samples: u64,
    /// What is known of the wheel.
    belief: Belief,
    apply_after: u64,
    divergence_window: u64,
    /// The sample at which the outstanding request is answered.
    pending_until: Option<u64>,
    /// The sample at which the latest refit took over, and the observer's resets then.
    applied_at: Option<(u64, u64)>,
    shared: Arc<Shared>,
    worker: Option<JoinHandle<()>>,
    health: ObserverHealth,
}

impl WheelRefitObserver {
    /// Wraps `inner`; starts its worker thread and allocates both buffers here.
    pub fn new(inner: KalmanObserver) -> std::io::Result<WheelRefitObserver> {
        let calibrated = Arc::clone(inner.design());
        let settings = calibrated.settings().wheel_refit.clone();
        let vehicle = calibrated.vehicle();
        let fs = vehicle.sample_rate_hz;
        let samples_of = |s: f64| (s * fs).round().max(1.0) as u64;
        let window = samples_of(settings.window_s) as usize;
        let shared = Arc::new(Shared {
            mailbox: Mutex::new(Mailbox::default()),
            wake: Condvar::new(),
        });
        let worker = {
            let shared = Arc::clone(&shared);
            let calibrated = Arc::clone(&calibrated);
            let settings = settings.clone();
            std::thread::Builder::new()
                .name("wheel-refit".into())
                .spawn(move || work(&shared, &calibrated, &settings))?
        };
        Ok(WheelRefitObserver {
            inner,
            block: Vec::with_capacity(window),
            spare: Vec::with_capacity(window),
            window,
            last_t_s: f64::NAN,
            block_has_gap: false,
            sample_period_s: 1.0 / fs,
            samples: 0,
            belief: Belief::prior(calibrated.wheel(), &settings),
            apply_after: samples_of(settings.apply_after_s),
            divergence_window: samples_of(settings.divergence_window_s),
            pending_until: None,
            applied_at: None,
            settings,
            calibrated,
            shared,
            worker: Some(worker),
            health: ObserverHealth::default(),
        })
    }

    /// The wheel the observer uses now: (m_us kg, k_t N/m), its design's.
    pub fn wheel(&self) -> (f64, f64) {
        self.inner.design().wheel()
    }

    /// The wrapped observer.
    pub fn observer(&self) -> &KalmanObserver {
        &self.inner
    }

    /// Hands the full block to the worker and starts the next one in the other buffer (back
    /// from the worker by now: its answer is taken at most a block after the request).
    fn request(&mut self) {
        let next = std::mem::take(&mut self.spare);
        let full = std::mem::replace(&mut self.block, next);
        if let Ok(mut mb) = self.shared.mailbox.lock() {
            mb.job = Some((full, self.wheel(), self.belief));
            self.pending_until = Some(self.samples + self.apply_after);
            self.shared.wake.notify_one();
        }
    }

    /// Waits for the worker's answer and applies it.
    fn collect(&mut self) {
        self.pending_until = None;
        let Ok(mut mb) = self.shared.mailbox.lock() else {
            return;
        };
        // Every job is answered (a panic inside the refit is one too), so this ends.
        while mb.done.is_none() && !mb.quit {
            mb = match self.shared.wake.wait(mb) {
                Ok(g) => g,
                Err(_) => return,
            };
        }
        let Some((outcome, belief, buf)) = mb.done.take() else {
            return;
        };
        self.spare = buf;
        self.spare.clear();
        self.belief = belief;
        match outcome {
            Outcome::Redesigned(design) => {
                let old = self.inner.replace_design(design);
                mb.retired = Some(old);
                self.health.wheel_refits += 1;
                self.applied_at = Some((self.samples, self.inner.health().resets));
            }
            Outcome::Kept => {}
            Outcome::Refused => self.health.wheel_refits_refused += 1,
        }
    }

    /// Puts the calibrated wheel back after a divergence that followed a refit.
    fn watch_divergence(&mut self) {
        let Some((at, resets)) = self.applied_at else {
            return;
        };
        if self.samples > at + self.divergence_window {
            self.applied_at = None;
        } else if self.inner.health().resets > resets {
            let old = self.inner.replace_design(Arc::clone(&self.calibrated));
            if let Ok(mut mb) = self.shared.mailbox.lock() {
                mb.retired = Some(old);
            }
            self.belief = Belief::prior(self.calibrated.wheel(), &self.settings);
            self.health.wheel_refit_resets += 1;
            self.applied_at = None;
        }
    }
}

impl Drop for WheelRefitObserver {
    fn drop(&mut self) {
        if let Ok(mut mb) = self.shared.mailbox.lock() {
            mb.quit = true;
            self.shared.wake.notify_all();
        }
        if let Some(h) = self.worker.take() {
            let _ = h.join();
        }
    }
}

/// The worker: answers each job until told to quit.
fn work(shared: &Shared, calibrated: &KalmanDesign, settings: &WheelRefitSettings) {
    let vehicle = calibrated.vehicle();
    let cal = calibrated.wheel();
    let identify = SelfCalibSettings {
        road_scale: vehicle.road_scale,
        max_rel_std_err: settings.max_block_rel_std_err,
        // A block of one or two minutes does not determine the road's waviness well enough to
        // whiten for it: with the whitening every 60 s block of the tests' drives was refused,
        // and it costs each block 18 m of rows after every stop.
        whiten_taps: 0,
        // The window's channels come through the car's alignment already: one that still
        // disagrees is not a window to learn from.
        correct_channels: false,
        ..SelfCalibSettings::default()
    };
    loop {
        let (buf, in_use, belief) = {
            let Ok(mut mb) = shared.mailbox.lock() else {
                return;
            };
            loop {
                mb.retired = None;
                if mb.quit {
                    return;
                }
                if let Some(job) = mb.job.take() {
                    break job;
                }
                mb = match shared.wake.wait(mb) {
                    Ok(g) => g,
                    Err(_) => return,
                };
            }
        };
        let (outcome, belief) = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            refit(
                &buf,
                vehicle.sample_rate_hz,
                &identify,
                settings,
                calibrated,
                (in_use, belief),
                cal,
            )
        }))
        .unwrap_or((Outcome::Refused, belief));
        let Ok(mut mb) = shared.mailbox.lock() else {
            return;
        };
        mb.done = Some((outcome, belief, buf));
        shared.wake.notify_all();
    }
}

/// One refit: the block `samples` folded into `belief`, and the wheel to use (see the module
/// docs).
fn refit(
    samples: &[DriveSample],
    fs: f64,
    identify: &SelfCalibSettings,
    settings: &WheelRefitSettings,
    calibrated: &KalmanDesign,
    (in_use, belief): ((f64, f64), Belief),
    cal: (f64, f64),
) -> (Outcome, Belief) {
    let Ok(id) = self_calibrate(samples, fs, identify) else {
        return (Outcome::Refused, belief);
    };
    let hours = samples.len() as f64 / fs / 3600.0;
    let drift = settings.k_t_drift_per_hour.powi(2) * hours;
    let belief = Belief {
        log_m_us: update(belief.log_m_us, &id.m_us, settings.block_bias),
        log_k_t: update(
            (belief.log_k_t.0, belief.log_k_t.1 + drift),
            &id.k_t,
            settings.block_bias,
        ),
    };
    let step = |now: f64, want: f64, cal: f64| -> f64 {
        let r = settings.max_step;
        want.clamp(now * (1.0 - r), now * (1.0 + r))
            .clamp(cal * settings.min_ratio, cal * settings.max_ratio)
    };
    let m_us = step(in_use.0, belief.log_m_us.0.exp(), cal.0);
    let k_t = step(in_use.1, belief.log_k_t.0.exp(), cal.1);
    let moved = |new: f64, old: f64| (new / old - 1.0).abs() >= settings.min_change;
    if !(moved(m_us, in_use.0) || moved(k_t, in_use.1)) {
        return (Outcome::Kept, belief);
    }
    match calibrated.with_wheel(m_us, k_t) {
        Ok(d) => (Outcome::Redesigned(Arc::new(d)), belief),
        Err(_) => (Outcome::Refused, belief),
    }
}

impl RoadObserver for WheelRefitObserver {
    fn step(&mut self, m: &Measurement) -> Option<RoadOutput> {
        let out = self.inner.step(m);
        let dt = m.t_s - self.last_t_s;
        if !(dt > 0.5 * self.sample_period_s && dt < GAP_PERIODS * self.sample_period_s)
            && self.last_t_s.is_finite()
        {
            self.block_has_gap = true;
        }
        self.last_t_s = m.t_s;
        // Within the capacity reserved at construction: no allocation.
        self.block.push(DriveSample {
            m: *m,
            z_r_true_m: None,
            class_true: None,
        });
        self.samples += 1;
        self.watch_divergence();
        if self.pending_until == Some(self.samples) {
            self.collect();
        }
        if self.block.len() >= self.window {
            // The previous answer is always taken by now (`apply_after_s` ≤ `window_s`).
            if self.settings.enabled && !self.block_has_gap && self.pending_until.is_none() {
                self.request();
            } else {
                if self.block_has_gap {
                    self.health.wheel_refits_refused += 1;
                }
                self.block.clear();
            }
            self.block_has_gap = false;
        }
        out
    }

    fn lag_samples(&self) -> usize {
        self.inner.lag_samples()
    }

    fn finish(&mut self, out: &mut dyn FnMut(RoadOutput)) {
        self.inner.finish(out);
    }

    fn health(&self) -> ObserverHealth {
        ObserverHealth {
            wheel_refits: self.health.wheel_refits,
            wheel_refits_refused: self.health.wheel_refits_refused,
            wheel_refit_resets: self.health.wheel_refit_resets,
            ..self.inner.health()
        }
    }

    fn sprung_mass_kg(&self) -> Option<f64> {
        self.inner.sprung_mass_kg()
    }

    fn body_accel_bias_mps2(&self) -> Option<f64> {
        self.inner.body_accel_bias_mps2()
    }

    fn wheel(&self) -> Option<(f64, f64)> {
        Some(WheelRefitObserver::wheel(self))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drive::Drive;
    use crate::observe::KalmanSettings;
    use crate::sim::quarter_car::{SimulationOptions, simulate};
    use crate::sim::scenario::build_scenario;
    use crate::vehicle::{SensorNoise, VehicleConfig};

    /// The sedan's random-ISO drive (260 s at 30 km/h, classes A–F) with a tyre 15 % stiffer
    /// than the sedan's, and an observer for the sedan as calibrated, refitting every 60 s.
    fn stiffer_tyre_drive() -> (Drive, VehicleConfig, KalmanSettings) {
        stiffer_tyre_on("random-iso")
    }

    /// [`stiffer_tyre_drive`] on another of the built-in scenarios.
    fn stiffer_tyre_on(scenario: &str) -> (Drive, VehicleConfig, KalmanSettings) {
        let car = VehicleConfig::preset("sedan").unwrap();
        let mut truth = car.quarter_car.clone();
        truth.k_t_n_per_m *= 1.15;
        let spec = build_scenario(scenario, &car, 3).unwrap();
        let opts = SimulationOptions::noisy(SensorNoise::REALISTIC, 1003);
        let drive = simulate(&spec, &truth, &opts, None).unwrap();
        let mut settings = KalmanSettings::default();
        settings.wheel_refit.window_s = 60.0;
        settings.wheel_refit.apply_after_s = 1.0;
        (drive, car, settings)
    }

    fn observer(car: &VehicleConfig, settings: &KalmanSettings) -> WheelRefitObserver {
        WheelRefitObserver::new(KalmanObserver::new(car, settings).unwrap()).unwrap()
    }

    #[test]
    fn follows_a_stiffer_tyre_and_replays_bit_for_bit() {
        let (drive, car, settings) = stiffer_tyre_drive();
        let k_true = 1.15 * car.quarter_car.k_t_n_per_m;
        let run = || {
            let mut o = observer(&car, &settings);
            let mut road = Vec::with_capacity(drive.samples.len());
            for s in &drive.samples {
                if let Some(out) = o.step(&s.m) {
                    road.push(out.z_r_hat_m.to_bits());
                }
            }
            (road, o.wheel(), o.health())
        };
        let (road, (m_us, k_t), health) = run();
        assert!(health.wheel_refits >= 1, "{health:?}");
        assert_eq!(health.wheel_refit_resets, 0, "{health:?}");
        let (was, now) = (
            (car.quarter_car.k_t_n_per_m / k_true - 1.0).abs(),
            (k_t / k_true - 1.0).abs(),
        );
        assert!(
            now < 0.08 && now < was,
            "k_t {k_t:.0} against {k_true:.0} (calibrated {was:.3} off)"
        );
        let m_rel = m_us / car.quarter_car.m_us_kg - 1.0;
        assert!(m_rel.abs() < 0.15, "m_us {m_us:.2} ({m_rel:+.3})");
        // The swaps happen at samples fixed by the data, whatever the worker's timing.
        let (again, wheel_again, _) = run();
        assert_eq!((m_us, k_t), wheel_again);
        assert!(road == again, "the road estimate differs between two runs");
    }

    #[test]
    fn every_estimate_carries_the_wheel_the_observer_uses_then() {
        use crate::methods::{ClassifierMethod, MethodSettings, ObserverMethod, build_pipeline};
        let (drive, car, kalman) = stiffer_tyre_drive();
        let mut settings = MethodSettings::default();
        settings.observer.kalman = kalman;
        let run = |method| {
            let mut p = build_pipeline(method, ClassifierMethod::Spatial, &car, &settings).unwrap();
            let mut out: Vec<_> = drive.samples.iter().filter_map(|s| p.push(&s.m)).collect();
            p.finish(&mut |e| out.push(e));
            out
        };
        let estimates = run(ObserverMethod::Kalman);
        assert_eq!(estimates.len(), drive.samples.len());
        let calibrated = (car.quarter_car.m_us_kg, car.quarter_car.k_t_n_per_m);
        assert_eq!((estimates[0].m_us_kg, estimates[0].k_t_n_per_m), calibrated);
        // The wheel changes only where a refit takes over: one value per refit, plus the
        // calibrated one before the first.
        let mut changes = 0;
        for pair in estimates.windows(2) {
            if (pair[0].m_us_kg, pair[0].k_t_n_per_m) != (pair[1].m_us_kg, pair[1].k_t_n_per_m) {
                changes += 1;
                assert_eq!(pair[1].wheel_refits, pair[0].wheel_refits + 1);
            }
        }
        let last = estimates.last().unwrap();
        assert!(changes >= 1, "the stiffer tyre was never taken over");
        assert_eq!(changes, last.wheel_refits);
        assert!(last.k_t_n_per_m > calibrated.1, "{}", last.k_t_n_per_m);
        // An observer without a physical model has no wheel: 0, never NaN.
        let paper = run(ObserverMethod::Paper);
        assert!(
            paper
                .iter()
                .all(|e| e.m_us_kg == 0.0 && e.k_t_n_per_m == 0.0)
        );
    }

    #[test]
    fn a_reset_after_a_refit_restores_the_calibrated_wheel() {
        let (drive, car, settings) = stiffer_tyre_drive();
        let mut o = observer(&car, &settings);
        let calibrated = (car.quarter_car.m_us_kg, car.quarter_car.k_t_n_per_m);
        let mut jumped = false;
        for s in &drive.samples {
            let mut m = s.m;
            if jumped {
                m.t_s += 5.0;
            } else if o.health().wheel_refits == 1 {
                // A 5 s hole in the time column: too long to predict through, a reset.
                jumped = true;
                m.t_s += 5.0;
            }
            o.step(&m);
            if jumped {
                break;
            }
        }
        assert!(jumped, "no refit took over: {:?}", o.health());
        assert_eq!(o.health().wheel_refit_resets, 1, "{:?}", o.health());
        assert_eq!(o.wheel(), calibrated);
        assert_eq!(
            o.observer().design().vehicle().quarter_car.k_t_n_per_m,
            calibrated.1
        );
    }

    #[test]
    fn a_block_with_a_hole_in_its_time_column_is_skipped() {
        // The highway drive's 60 s blocks identify the wheel well (standard errors of a few %).
        let (drive, car, settings) = stiffer_tyre_on("highway");
        // Through the end of the first 60 s block and its answer, with and without 0.5 s of
        // samples dropped in its middle (the self-calibration assumes evenly spaced samples).
        let first_block_done = (62.0 * drive.sample_rate_hz) as usize;
        let refused_after_first_block = |hole: bool| {
            let mut o = observer(&car, &settings);
            for (k, s) in drive.samples[..first_block_done].iter().enumerate() {
                if hole && (6000..6100).contains(&k) {
                    continue;
                }
                o.step(&s.m);
            }
            o.health().wheel_refits_refused
        };
        assert_eq!(
            refused_after_first_block(true),
            refused_after_first_block(false) + 1
        );
    }

    #[test]
    fn garbage_forces_never_move_the_wheel_out_of_its_bounds() {
        let (drive, car, settings) = stiffer_tyre_on("highway");
        let q = &car.quarter_car;
        let mut rng = crate::sim::rng::Rng::new(5);
        type Spoil = fn(&mut Measurement, f64);
        let spoils: [(&str, Spoil); 3] = [
            ("force ×10", |m, _| m.f_damper_n *= 10.0),
            ("force noise", |m, r| m.f_damper_n = 500.0 * r),
            ("wheel accelerometer ×3", |m, _| m.zdd_us_mps2 *= 3.0),
        ];
        for (what, spoil) in spoils {
            let mut o = observer(&car, &settings);
            for s in &drive.samples {
                let mut m = s.m;
                spoil(&mut m, rng.gaussian());
                if let Some(out) = o.step(&m) {
                    assert!(out.z_r_hat_m.is_finite(), "{what}");
                }
            }
            let (m_us, k_t) = o.wheel();
            let within = |v: f64, cal: f64| {
                (settings.wheel_refit.min_ratio..=settings.wheel_refit.max_ratio)
                    .contains(&(v / cal))
            };
            assert!(
                within(m_us, q.m_us_kg) && within(k_t, q.k_t_n_per_m),
                "{what}: wheel ({m_us}, {k_t}) out of bounds, {:?}",
                o.health()
            );
        }
    }

    #[test]
    fn bad_settings_are_named() {
        let mut s = WheelRefitSettings {
            window_s: 10.0,
            ..WheelRefitSettings::default()
        };
        let e = s.validate().unwrap_err().to_string();
        assert!(e.contains("wheel_refit.window_s"), "{e}");
        s.window_s = 120.0;
        s.max_ratio = 0.5;
        let e = s.validate().unwrap_err().to_string();
        assert!(e.contains("wheel_refit.max_ratio"), "{e}");
        assert!(WheelRefitSettings::default().validate().is_ok());
    }
}
