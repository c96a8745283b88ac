//! The gateway's input interface: what the pipeline tells it, independent of the IPC that carries
//! it.
//!
//! The services publish over iceoryx2, whose ports are not `Send`; an input thread owns them and
//! turns every message into an [`Input`] sent over a tokio channel to the async side. Tests and
//! benchmarks feed the same channel directly, so everything above it runs without shared memory.

use roadprof_estimator::iso8608::IsoClass;
use roadprof_estimator::methods::{ClassifierMethod, MethodSettings, ObserverMethod};
use tokio::sync::oneshot;

pub use roadprof_proto::zenoh::{EventMessage, Status};
pub use roadprof_proto::{Corner, ServiceKind};

/// The services whose heartbeats the gateway follows (not itself).
pub const PIPELINE_SERVICES: [ServiceKind; 3] = [
    ServiceKind::Acquisition,
    ServiceKind::Observer,
    ServiceKind::Classifier,
];

/// The service named `name` (`observer`).
pub fn service_from_name(name: &str) -> Option<ServiceKind> {
    ServiceKind::ALL.into_iter().find(|k| k.name() == name)
}

/// The latest road state of one corner (what the classifier publishes per sample).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CornerState {
    /// The corner.
    pub corner: Corner,
    /// Sample sequence number (from acquisition; gaps are lost samples).
    pub seq: u64,
    /// Drive time of the sample, s.
    pub t_s: f64,
    /// Distance driven, m.
    pub distance_m: f64,
    /// Speed, m/s.
    pub speed_mps: f64,
    /// ISO 8608 class, `None` while no decision is made.
    pub class: Option<IsoClass>,
    /// Displacement PSD at n0 = 0.1 cycles/m, m³.
    pub gd_n0_m3: f64,
    /// Dominant temporal frequency of the road, Hz.
    pub freq_hz: f64,
    /// Road amplitude, m.
    pub amplitude_m: f64,
    /// Confidence of the class, 0..=1.
    pub confidence: f64,
    /// Fitted ISO 8608 waviness (NaN when unknown).
    pub waviness: f64,
    /// A short event reported on this state's sample.
    pub event: Option<EventMessage>,
    /// Decision status.
    pub status: Status,
    /// When the classifier published this state, host `CLOCK_MONOTONIC` ns (0 = unknown).
    pub t_ns: u64,
    /// When acquisition published the sample behind it, host `CLOCK_MONOTONIC` ns (0 =
    /// unknown): the start of the end-to-end latency.
    pub source_t_ns: u64,
    /// Sprung mass the observer's model uses for this corner, kg (online-adapted); NaN when
    /// the observer has none.
    pub m_s_kg: f64,
    /// Unsprung mass the observer's model uses for this corner, kg (the online wheel refit
    /// once one took over); NaN when the observer has none.
    pub m_us_kg: f64,
    /// Tyre stiffness the observer's model uses for this corner, N/m (as `m_us_kg`); NaN when
    /// the observer has none.
    pub k_t_n_per_m: f64,
    /// The body accelerometer's bias the observer takes off this corner's channel, m/s² (read
    /// off the stops; 0 while none is); NaN when the observer has no physical model.
    pub body_accel_bias_mps2: f64,
    /// Times the observer's online adaptation reset to the calibrated car so far (cumulative
    /// since the observer started).
    pub adaptation_resets: u32,
    /// Online wheel refits (m_us, k_t) that took over so far (cumulative since the observer
    /// started).
    pub wheel_refits: u32,
    /// Times a refit wheel was followed by an observer reset and the calibrated one restored
    /// (cumulative since the observer started).
    pub wheel_refit_resets: u32,
    /// Stops left out of the body accelerometer's bias because the car moved there (cumulative
    /// since the observer started).
    pub moving_stops: u32,
}

/// One road-height estimate of one corner (what the observer publishes per sample).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoadPoint {
    /// The corner.
    pub corner: Corner,
    /// Sample sequence number.
    pub seq: u64,
    /// Drive time, s.
    pub t_s: f64,
    /// Estimated road height, m.
    pub z_r_m: f64,
    /// Whether the estimate is valid (settled, from a valid sample).
    pub valid: bool,
}

/// A service's heartbeat: it is alive, and its cumulative counters since it started.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counters {
    /// Samples processed.
    pub samples: u64,
    /// Invalid samples (NaN/inf/out of range: missing observations).
    pub invalid: u64,
    /// Messages lost upstream (`seq` gaps) plus failed sends.
    pub dropped: u64,
}

/// Everything the input side delivers to the gateway.
#[derive(Debug, Clone, PartialEq)]
pub enum Input {
    /// A corner's new road state (classifier output).
    State(CornerState),
    /// A corner's new road estimate (observer output).
    Road(RoadPoint),
    /// A service is alive; its cumulative counters.
    Heartbeat {
        /// Which service.
        service: ServiceKind,
        /// Its counters since it started (a decrease means it restarted).
        counters: Counters,
    },
    /// The drive of a corner is over (a recorded drive went through): publish what is pending.
    EndOfDrive {
        /// Which corner.
        corner: Corner,
    },
    /// The observer's estimate of a corner stopped being valid (a reset or a gap).
    ObserverReset {
        /// Which corner.
        corner: Corner,
    },
    /// The vehicle service's fused state at the front axle.
    Vehicle(roadprof_proto::VehicleState),
    /// A corner has driven a segment of road.
    Segment {
        /// Which corner.
        corner: Corner,
        /// Its summary.
        segment: roadprof_estimator::classify::RoadSegment,
        /// Where it lies, as far as the drive has position fixes.
        place: roadprof_service::wire::SegmentPlace,
    },
}

/// The methods a pipeline runs and their effective settings, as the services report them.
#[derive(Debug, Clone, PartialEq)]
pub struct EffectiveSettings {
    /// The observer's method.
    pub observer_method: ObserverMethod,
    /// The classifier's method.
    pub classifier_method: ClassifierMethod,
    /// Every group's settings.
    pub settings: MethodSettings,
}

/// Why the services did not take or report settings.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ForwardError {
    /// A service refused the change of `field`; nothing was applied (earlier fields of the
    /// same change were put back).
    #[error("{service} refused {field}: {reason}")]
    Refused {
        /// Which service.
        service: &'static str,
        /// The dotted settings path.
        field: String,
        /// Its reason.
        reason: String,
    },
    /// A service did not answer in time or is not running.
    #[error("{service} did not answer: {reason}")]
    Unavailable {
        /// Which service.
        service: &'static str,
        /// What happened.
        reason: String,
    },
}

/// A request to the settings side (the input thread's settings clients).
#[derive(Debug)]
pub enum SettingsCommand {
    /// Ask observer and classifier for their effective settings.
    Get {
        /// Where the answer goes.
        reply: oneshot::Sender<Result<EffectiveSettings, ForwardError>>,
    },
    /// Send validated settings to observer and classifier; answer with what they applied.
    Apply {
        /// The complete, validated settings.
        settings: Box<MethodSettings>,
        /// Where the answer goes.
        reply: oneshot::Sender<Result<EffectiveSettings, ForwardError>>,
    },
}
