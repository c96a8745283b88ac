//! The per-sample chain observer → classifier, with look-ahead alignment.
//!
//! Each stage consumes one input per sample and, once its look-ahead (`lag_samples`) is filled,
//! emits exactly one output per input, for the input `lag` samples back; `finish` emits the
//! held-back outputs at the end of a drive. [`Pipeline`] pairs every output with the time and
//! speed of the sample it belongs to, so replay writes one row per input sample, in order.

use std::collections::VecDeque;

use crate::drive::Measurement;
use crate::iso8608::IsoClass;

/// One road-height output of an observer.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RoadOutput {
    /// Estimated road height under the tyre, m (finite; 0 when nothing is known yet).
    pub z_r_hat_m: f64,
    /// False when the estimate is not trustworthy (missing observation, reset just happened).
    pub valid: bool,
}

/// Counters an observer keeps about its own health.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ObserverHealth {
    /// Samples with a missing/non-finite channel the observer needed, and samples missing
    /// altogether (a gap in the time column), where the observer sees gaps.
    pub missing_samples: u64,
    /// Times the state was reset: divergence detected, or a gap too long to predict through.
    pub resets: u64,
    /// Times the online parameter adaptation (sprung mass) diverged and was reset to the
    /// calibrated value.
    pub adaptation_resets: u64,
    /// Online wheel refits that moved m_us or k_t and took over (see
    /// [`WheelRefitObserver`](crate::observe::WheelRefitObserver)).
    pub wheel_refits: u64,
    /// Online wheel refits whose window did not identify the wheel (refused by the
    /// self-calibration's checks).
    pub wheel_refits_refused: u64,
    /// Times a refit wheel was followed by an observer reset and the calibrated one restored.
    pub wheel_refit_resets: u64,
    /// Stops left out of the body accelerometer's bias because the body moved there: the speed
    /// read standing while the car drove, long enough to tell (see
    /// [`RoadObserver::body_accel_bias_mps2`]).
    pub moving_stops: u64,
}

/// A road observer: sensors in, road height out.
pub trait RoadObserver: Send {
    /// Processes one sample; returns the output for the sample `lag_samples()` back, or `None`
    /// while the look-ahead is filling. Never allocates.
    fn step(&mut self, m: &Measurement) -> Option<RoadOutput>;
    /// Look-ahead of this observer, samples (0 = strictly causal).
    fn lag_samples(&self) -> usize {
        0
    }
    /// Emits the outputs still held back by the look-ahead, in order.
    fn finish(&mut self, _out: &mut dyn FnMut(RoadOutput)) {}
    /// Health counters.
    fn health(&self) -> ObserverHealth;
    /// Current adaptive parameters (θ for the paper's observer), for plots; empty if none.
    fn parameters(&self) -> &[f64] {
        &[]
    }
    /// Sprung mass the observer's model uses now, kg (the online estimate when it adapts, else
    /// the calibrated value); `None` for an observer without a physical model (the paper's).
    fn sprung_mass_kg(&self) -> Option<f64> {
        None
    }
    /// Unsprung mass (kg) and tyre stiffness (N/m) the observer's model uses now (the online
    /// refit when it re-identifies the wheel, else the calibrated values); `None` for an
    /// observer without a physical model.
    fn wheel(&self) -> Option<(f64, f64)> {
        None
    }
    /// The body accelerometer's bias the observer takes off the channel, m/s² (read off the
    /// stops; 0 until one is clear); `None` for an observer that does not estimate it.
    fn body_accel_bias_mps2(&self) -> Option<f64> {
        None
    }
}

/// What a classifier sees per sample.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ClassifierInput {
    /// Time of the sample, s.
    pub t_s: f64,
    /// Speed, m/s.
    pub v_mps: f64,
    /// Road estimate for this sample.
    pub road: RoadOutput,
}

/// Roughness figures for one sample.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Roughness {
    /// Dominant road frequency (eq. 20), Hz; 0 when unknown.
    pub freq_hz: f64,
    /// Road amplitude (eqs. 21–22), m; 0 when unknown.
    pub amplitude_m: f64,
    /// Roughness PSD (eq. 23), m²/Hz; 0 when unknown.
    pub psd_m2_per_hz: f64,
    /// ISO displacement PSD at n0, m³; 0 when unknown.
    pub gd_n0_m3: f64,
    /// Decided class; `None` while no decision is made (start-up, standing still, invalid input).
    pub class: Option<IsoClass>,
    /// Fitted ISO 8608 waviness w of Gd(n) = Gd(n0)·(n/n0)^-w; 0 when unknown (never NaN).
    pub waviness: f64,
    /// A short event (pothole, bump, joint) found at or just before this sample's distance;
    /// reported on one sample only.
    pub event: Option<RoadEvent>,
}

/// What kind of short event a road feature is: laid on a simulated road
/// ([`crate::sim::RoadFeature`]) or found by a classifier ([`RoadEvent`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FeatureKind {
    /// A hole with a flat bottom and raised-cosine edges (negative height).
    Pothole,
    /// A 1−cos speed bump (positive height).
    Bump,
    /// An expansion joint: a short slot across the road (like a narrow pothole).
    Joint,
}

impl FeatureKind {
    /// Lower-case name (`pothole`, `bump`, `joint`), as in the estimate CSV's `event` column.
    pub fn name(self) -> &'static str {
        match self {
            FeatureKind::Pothole => "pothole",
            FeatureKind::Bump => "bump",
            FeatureKind::Joint => "joint",
        }
    }
}

/// A short event on the road, kept out of the roughness estimate and reported on its own.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoadEvent {
    /// Pothole, bump or expansion joint.
    pub kind: FeatureKind,
    /// Extreme height relative to the road around it, m (negative = a hole).
    pub height_m: f64,
    /// Length along the road, m.
    pub length_m: f64,
    /// Distance travelled at the event's start, m (the classifier's own odometer).
    pub distance_m: f64,
}

impl Default for RoadEvent {
    fn default() -> Self {
        RoadEvent {
            kind: FeatureKind::Pothole,
            height_m: 0.0,
            length_m: 0.0,
            distance_m: 0.0,
        }
    }
}

/// A roughness classifier: road estimates in, roughness and class out.
pub trait RoughnessClassifier: Send {
    /// Processes one sample; returns the output for the sample `lag_samples()` back, or `None`
    /// while the look-ahead is filling. Never allocates.
    fn step(&mut self, input: &ClassifierInput) -> Option<Roughness>;
    /// Look-ahead, samples.
    fn lag_samples(&self) -> usize {
        0
    }
    /// Emits the outputs still held back, in order.
    fn finish(&mut self, _out: &mut dyn FnMut(Roughness)) {}
}

/// One row of the estimate CSV.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Estimate {
    /// Time of the sample this row describes, s.
    pub t_s: f64,
    /// Speed at that sample, m/s.
    pub v_mps: f64,
    /// Road estimate.
    pub road: RoadOutput,
    /// Roughness and class.
    pub roughness: Roughness,
    /// Sprung mass of the observer's model when this row came out of the observer, kg; 0 when
    /// the observer has none (see [`RoadObserver::sprung_mass_kg`]).
    pub m_s_kg: f64,
    /// Unsprung mass of the observer's model then, kg; 0 when the observer has none (see
    /// [`RoadObserver::wheel`]).
    pub m_us_kg: f64,
    /// Tyre stiffness of the observer's model then, N/m; 0 when the observer has none.
    pub k_t_n_per_m: f64,
    /// The body accelerometer's bias the observer took off the channel then, m/s²; 0 while
    /// none is (see [`RoadObserver::body_accel_bias_mps2`]).
    pub body_accel_bias_mps2: f64,
    /// The observer's adaptation resets so far, saturated (see [`AlignedRoad`]).
    pub adaptation_resets: u32,
    /// The observer's online wheel refits that took over so far, saturated.
    pub wheel_refits: u32,
    /// The observer's restores of the calibrated wheel after a reset so far, saturated.
    pub wheel_refit_resets: u32,
    /// The stops the observer left out of the body accelerometer's bias so far, saturated.
    pub moving_stops: u32,
}

/// A road output paired with the time and speed of the sample it belongs to: what the observer
/// stage hands to the classifier stage (in one process, or across processes as a message).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AlignedRoad {
    /// Time of the sample, s.
    pub t_s: f64,
    /// Speed at the sample, m/s.
    pub v_mps: f64,
    /// The road estimate for that sample.
    pub road: RoadOutput,
    /// Sprung mass of the observer's model when the estimate came out, kg; 0 when the
    /// observer has none (see [`RoadObserver::sprung_mass_kg`]).
    pub m_s_kg: f64,
    /// Unsprung mass of the observer's model when the estimate came out, kg; 0 when the
    /// observer has none (see [`RoadObserver::wheel`]).
    pub m_us_kg: f64,
    /// Tyre stiffness of the observer's model when the estimate came out, N/m; 0 when the
    /// observer has none.
    pub k_t_n_per_m: f64,
    /// The body accelerometer's bias the observer took off the channel when the estimate came
    /// out, m/s²; 0 while none is, or when the observer does not estimate it (see
    /// [`RoadObserver::body_accel_bias_mps2`]).
    pub body_accel_bias_mps2: f64,
    /// The observer's adaptation resets so far ([`ObserverHealth::adaptation_resets`],
    /// saturated), so that it reaches the services downstream.
    pub adaptation_resets: u32,
    /// The observer's online wheel refits that took over so far
    /// ([`ObserverHealth::wheel_refits`], saturated).
    pub wheel_refits: u32,
    /// The observer's restores of the calibrated wheel after a reset so far
    /// ([`ObserverHealth::wheel_refit_resets`], saturated).
    pub wheel_refit_resets: u32,
    /// The stops the observer left out of the body accelerometer's bias so far
    /// ([`ObserverHealth::moving_stops`], saturated).
    pub moving_stops: u32,
}

impl AlignedRoad {
    /// The estimate of this sample with the classifier's `roughness` for it.
    pub fn with(self, roughness: Roughness) -> Estimate {
        Estimate {
            t_s: self.t_s,
            v_mps: self.v_mps,
            road: self.road,
            roughness,
            m_s_kg: self.m_s_kg,
            m_us_kg: self.m_us_kg,
            k_t_n_per_m: self.k_t_n_per_m,
            body_accel_bias_mps2: self.body_accel_bias_mps2,
            adaptation_resets: self.adaptation_resets,
            wheel_refits: self.wheel_refits,
            wheel_refit_resets: self.wheel_refit_resets,
            moving_stops: self.moving_stops,
        }
    }
}

fn saturated(n: u64) -> u32 {
    u32::try_from(n).unwrap_or(u32::MAX)
}

/// `road` of the sample at (`t_s`, `v_mps`) with the model and counters `observer` has now.
fn aligned(observer: &dyn RoadObserver, t_s: f64, v_mps: f64, road: RoadOutput) -> AlignedRoad {
    let (m_us_kg, k_t_n_per_m) = observer.wheel().unwrap_or((0.0, 0.0));
    let health = observer.health();
    AlignedRoad {
        t_s,
        v_mps,
        road,
        m_s_kg: observer.sprung_mass_kg().unwrap_or(0.0),
        m_us_kg,
        k_t_n_per_m,
        body_accel_bias_mps2: observer
            .body_accel_bias_mps2()
            .filter(|b| b.is_finite())
            .unwrap_or(0.0),
        adaptation_resets: saturated(health.adaptation_resets),
        wheel_refits: saturated(health.wheel_refits),
        wheel_refit_resets: saturated(health.wheel_refit_resets),
        moving_stops: saturated(health.moving_stops),
    }
}

/// An observer with its look-ahead alignment: one [`AlignedRoad`] out per sample in, delayed by
/// the observer's lag. The observer service runs exactly this; offline replay runs it inside
/// [`Pipeline`], so both give the same bits.
pub struct ObserverStage {
    observer: Box<dyn RoadObserver>,
    /// (t, v) of samples whose road output has not come out of the observer yet.
    pending: VecDeque<(f64, f64)>,
}

impl ObserverStage {
    /// Wraps `observer`; allocates its alignment buffer once, here.
    pub fn new(observer: Box<dyn RoadObserver>) -> Self {
        let pending = VecDeque::with_capacity(observer.lag_samples() + 2);
        ObserverStage { observer, pending }
    }

    /// The observer (for health and parameters).
    pub fn observer(&self) -> &dyn RoadObserver {
        self.observer.as_ref()
    }

    /// Look-ahead, samples.
    pub fn lag_samples(&self) -> usize {
        self.observer.lag_samples()
    }

    /// Processes one sample; returns the aligned output for the sample `lag_samples()` back.
    pub fn push(&mut self, m: &Measurement) -> Option<AlignedRoad> {
        self.pending.push_back((m.t_s, m.v_mps));
        let road = self.observer.step(m)?;
        let (t_s, v_mps) = self.pending.pop_front()?;
        Some(aligned(self.observer.as_ref(), t_s, v_mps, road))
    }

    /// Flushes the outputs held back by the look-ahead (end of drive), in order.
    pub fn finish(&mut self, out: &mut dyn FnMut(AlignedRoad)) {
        let pending = &mut self.pending;
        // The model as it is when the drive ends stamps every held-back output.
        let stamp = aligned(self.observer.as_ref(), 0.0, 0.0, RoadOutput::default());
        self.observer.finish(&mut |road| {
            if let Some((t_s, v_mps)) = pending.pop_front() {
                out(AlignedRoad {
                    t_s,
                    v_mps,
                    road,
                    ..stamp
                });
            }
        });
        self.pending.clear();
    }
}

/// A classifier with its look-ahead alignment: one [`Estimate`] out per [`AlignedRoad`] in.
pub struct ClassifierStage {
    classifier: Box<dyn RoughnessClassifier>,
    /// Inputs whose roughness has not come out yet.
    pending: VecDeque<AlignedRoad>,
}

impl ClassifierStage {
    /// Wraps `classifier`; allocates its alignment buffer once, here.
    pub fn new(classifier: Box<dyn RoughnessClassifier>) -> Self {
        let pending = VecDeque::with_capacity(classifier.lag_samples() + 2);
        ClassifierStage {
            classifier,
            pending,
        }
    }

    /// Look-ahead, samples.
    pub fn lag_samples(&self) -> usize {
        self.classifier.lag_samples()
    }

    /// Processes one aligned road sample; returns the estimate for the one `lag_samples()` back.
    pub fn push(&mut self, input: &AlignedRoad) -> Option<Estimate> {
        self.pending.push_back(*input);
        let roughness = self.classifier.step(&ClassifierInput {
            t_s: input.t_s,
            v_mps: input.v_mps,
            road: input.road,
        })?;
        let a = self.pending.pop_front()?;
        Some(a.with(roughness))
    }

    /// Flushes the estimates held back by the look-ahead (end of drive), in order.
    pub fn finish(&mut self, out: &mut dyn FnMut(Estimate)) {
        let pending = &mut self.pending;
        self.classifier.finish(&mut |roughness| {
            if let Some(a) = pending.pop_front() {
                out(a.with(roughness));
            }
        });
        self.pending.clear();
    }
}

/// Observer and classifier stages chained, outputs aligned to their input samples.
pub struct Pipeline {
    observer: ObserverStage,
    classifier: ClassifierStage,
}

impl Pipeline {
    /// Chains `observer` and `classifier`.
    pub fn new(observer: Box<dyn RoadObserver>, classifier: Box<dyn RoughnessClassifier>) -> Self {
        Pipeline {
            observer: ObserverStage::new(observer),
            classifier: ClassifierStage::new(classifier),
        }
    }

    /// Total look-ahead, samples.
    pub fn lag_samples(&self) -> usize {
        self.observer.lag_samples() + self.classifier.lag_samples()
    }

    /// The observer (for health and parameters).
    pub fn observer(&self) -> &dyn RoadObserver {
        self.observer.observer()
    }

    /// Processes one sample; returns the estimate for the sample `lag_samples()` back.
    pub fn push(&mut self, m: &Measurement) -> Option<Estimate> {
        let aligned = self.observer.push(m)?;
        self.classifier.push(&aligned)
    }

    /// Flushes everything held back by look-ahead, in order.
    pub fn finish(&mut self, out: &mut dyn FnMut(Estimate)) {
        let classifier = &mut self.classifier;
        self.observer.finish(&mut |aligned| {
            if let Some(e) = classifier.push(&aligned) {
                out(e);
            }
        });
        self.classifier.finish(out);
    }
}
