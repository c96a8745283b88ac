//! Why a service stops with an error, and whether restarting it could help.
//!
//! Permanent errors (a bad boot configuration, a method that cannot be built from it, a drive
//! CSV that does not parse) end the process with exit status 2: `roadprof up` and systemd
//! (`RestartPreventExitStatus=2`) do not restart it, because the next start would fail the same
//! way. Transient errors (iceoryx2 resources, e.g. shared memory of a dead predecessor not yet
//! cleaned up) end it with status 1 and are restarted.

use roadprof_estimator::EstimatorError;
use thiserror::Error;

use crate::config::ConfigError;
use crate::csv_io::CsvError;
use crate::ipc::IpcError;

/// A service failure, with its transient/permanent class ([`ServiceError::is_permanent`]).
#[derive(Debug, Error)]
pub enum ServiceError {
    /// The boot configuration (file or options) is invalid. Permanent.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The configured method cannot be built for this vehicle and these settings. Permanent.
    #[error("cannot build the {stage}: {source}")]
    Method {
        /// `observer` or `classifier`.
        stage: &'static str,
        /// The core's reason.
        source: EstimatorError,
    },
    /// The drive CSV cannot be read or parsed (file:line and column in the message). Permanent.
    #[error(transparent)]
    Csv(#[from] CsvError),
    /// The drive source (the simulator) failed. Permanent: it would fail again the same way.
    #[error("source: {0}")]
    Source(String),
    /// An iceoryx2 operation failed. Transient: a restart may succeed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
}

impl ServiceError {
    /// True when restarting the service cannot help.
    pub fn is_permanent(&self) -> bool {
        !matches!(self, ServiceError::Ipc(_))
    }

    /// The process exit status for this error: 2 permanent, 1 transient.
    pub fn exit_status(&self) -> i32 {
        if self.is_permanent() { 2 } else { 1 }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_ipc_failures_are_worth_a_restart() {
        let ipc = ServiceError::from(IpcError::new("create node", "busy"));
        assert!(!ipc.is_permanent());
        assert_eq!(ipc.exit_status(), 1);
        let config = ServiceError::from(ConfigError::Invalid {
            key: "pipeline.corners".into(),
            message: "9: expected 1..=4".into(),
        });
        assert_eq!(config.exit_status(), 2);
        assert_eq!(config.to_string(), "pipeline.corners: 9: expected 1..=4");
        let method = ServiceError::Method {
            stage: "observer",
            source: EstimatorError::OutOfRange {
                name: "lambda",
                value: -1.0,
                expected: "0 < lambda <= 1",
            },
        };
        assert!(method.is_permanent());
        assert!(
            method
                .to_string()
                .starts_with("cannot build the observer: ")
        );
        assert_eq!(ServiceError::Source("x".into()).exit_status(), 2);
    }
}
