//! The gateway's input interface: what the pipeline tells it, independent of the IPC that carries
//! it.
//!
//! The services publish over iceoryx2, whose ports are not `Send`; an input thread owns them and
//! turns every message into an [`Input`] sent over a tokio channel to the async side. Tests and
//! benchmarks feed the same channel directly, so everything above it runs without shared memory.

use roadprof_estimator::iso8608::IsoClass;
use roadprof_estimator::methods::MethodSettings;
use serde::{Deserialize, Serialize};
use tokio::sync::oneshot;

/// A suspension corner.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum Corner {
    /// Front left.
    FL,
    /// Front right.
    FR,
    /// Rear left.
    RL,
    /// Rear right.
    RR,
}

impl Corner {
    /// Every corner, in index order.
    pub const ALL: [Corner; 4] = [Corner::FL, Corner::FR, Corner::RL, Corner::RR];

    /// 0 = FL … 3 = RR.
    pub fn index(self) -> usize {
        self as usize
    }

    /// The corner with index `i`, if any.
    pub fn from_index(i: usize) -> Option<Corner> {
        Self::ALL.get(i).copied()
    }

    /// The corner's name as it appears in keys and labels (`FL`).
    pub fn as_str(self) -> &'static str {
        match self {
            Corner::FL => "FL",
            Corner::FR => "FR",
            Corner::RL => "RL",
            Corner::RR => "RR",
        }
    }

    /// Parses `FL`/`FR`/`RL`/`RR` (case-insensitive).
    pub fn parse(s: &str) -> Option<Corner> {
        Self::ALL
            .into_iter()
            .find(|c| c.as_str().eq_ignore_ascii_case(s))
    }
}

impl std::fmt::Display for Corner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What the classifier says about its decision (the `status` of the wire JSON).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    /// A class is decided from valid data.
    #[default]
    Ok,
    /// Not enough road seen yet (start-up, after a reset): no class.
    Settling,
    /// The car stands still: classification paused, no class.
    Standing,
    /// The input sample was invalid (missing observation): the estimate carries on.
    Invalid,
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
    /// Decision status.
    pub status: Status,
    /// When acquisition published the sample, ns since the Unix epoch (0 = unknown): the start of
    /// the end-to-end latency.
    pub acquired_unix_ns: u64,
    /// When the classifier published this state, ns since the Unix epoch (0 = unknown).
    pub published_unix_ns: u64,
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
    /// Distance driven, m.
    pub distance_m: f64,
    /// Estimated road height, m.
    pub z_r_m: f64,
    /// Whether the estimate is valid (settled, from a valid sample).
    pub valid: bool,
}

/// One of the pipeline's services.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ServiceKind {
    /// Sensor acquisition (simulator, CSV replay).
    Acquisition,
    /// Road observer.
    Observer,
    /// Roughness classifier.
    Classifier,
}

impl ServiceKind {
    /// Every service, in pipeline order.
    pub const ALL: [ServiceKind; 3] = [
        ServiceKind::Acquisition,
        ServiceKind::Observer,
        ServiceKind::Classifier,
    ];

    /// The service's name (`observer`).
    pub fn as_str(self) -> &'static str {
        match self {
            ServiceKind::Acquisition => "acquisition",
            ServiceKind::Observer => "observer",
            ServiceKind::Classifier => "classifier",
        }
    }

    /// Parses a service name.
    pub fn parse(s: &str) -> Option<ServiceKind> {
        Self::ALL.into_iter().find(|k| k.as_str() == s)
    }
}

/// A service's heartbeat: it is alive, and its cumulative counters since it started.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counters {
    /// Samples processed.
    pub samples: u64,
    /// Invalid samples (NaN/inf/out of range: missing observations).
    pub invalid: u64,
    /// Messages lost upstream (`seq` gaps) or dropped by a full buffer.
    pub dropped: u64,
    /// Estimator resets (divergence detected).
    pub resets: u64,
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
}

/// The methods a pipeline runs and their effective settings, as the services report them.
#[derive(Debug, Clone, PartialEq)]
pub struct EffectiveSettings {
    /// The observer's method name (`kalman`, `paper`).
    pub observer_method: String,
    /// The classifier's method name (`spatial`, `welch`, `paper`).
    pub classifier_method: String,
    /// Every group's settings.
    pub settings: MethodSettings,
}

/// Why the services did not take or report settings.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ForwardError {
    /// A service refused the change (it names the field); nothing was applied.
    #[error("{service} refused the settings: {reason}")]
    Refused {
        /// Which service.
        service: &'static str,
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
