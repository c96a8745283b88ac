//! `roadprof-observer`: subscribes to `roadprof/<vehicle>/samples`, runs the core's road
//! observer per corner and publishes `RoadEstimate`s on `roadprof/<vehicle>/estimates`.
//!
//! ```text
//! roadprof-observer [--config roadprof.toml] [--vehicle-id ID] [--vehicle V] [--lossless]
//! ```
//!
//! Per corner it runs exactly the core's `ObserverStage` (the offline pipeline's first half),
//! so the estimates are those of `roadprof replay` bit for bit. Everything around it — `seq`
//! pairing across the look-ahead, end of drive, live settings, entry and exit — is the shared
//! per-corner adapter of `roadprof_service::adapter`; this crate says only what an observer
//! corner is. A settings change restarts the observers' state (the new coefficients would not
//! fit the old state).
//!
//! Exit status: 0 = stopped by SIGINT/SIGTERM; 1 = iceoryx2 failure; 2 = configuration error.

use roadprof_estimator::EstimatorError;
use roadprof_estimator::methods::{MethodSettings, ObserverDesign, ObserverMethod};
use roadprof_estimator::observe::SolutionStore;
use roadprof_estimator::pipeline::ObserverStage;
use roadprof_estimator::vehicle::VehicleConfig;
use roadprof_proto::{Corner, CornerSample, RoadEstimate, ServiceKind, names};
use roadprof_service::adapter::{CornerStage, corner_service_main};
use roadprof_service::wire;
use roadprof_service::{BootConfig, ConfigError};

/// One corner of the observer service: the core's observer stage.
pub struct ObserverCorner {
    stage: ObserverStage,
}

impl CornerStage for ObserverCorner {
    type In = CornerSample;
    type Out = RoadEstimate;
    type Method = ObserverMethod;
    type Design = ObserverDesign;

    const KIND: ServiceKind = ServiceKind::Observer;
    const PROGRAM: &'static str = "roadprof-observer";
    const ABOUT: &'static str = "roadprof observer service: road height per corner";

    fn topics(vehicle: &str) -> (String, String) {
        (names::samples(vehicle), names::estimates(vehicle))
    }

    fn method(config: &BootConfig) -> Result<ObserverMethod, ConfigError> {
        config.observer_method()
    }

    fn design(
        method: ObserverMethod,
        vehicle: &VehicleConfig,
        settings: &MethodSettings,
        store: Option<&dyn SolutionStore>,
    ) -> Result<ObserverDesign, EstimatorError> {
        ObserverDesign::with_store(method, vehicle, settings, store)
    }

    fn build(design: &ObserverDesign) -> Self {
        ObserverCorner {
            stage: ObserverStage::new(design.observer()),
        }
    }

    fn lag_samples(&self) -> usize {
        self.stage.lag_samples()
    }

    fn is_invalid(input: &CornerSample) -> bool {
        input.invalid != 0
    }

    fn push(&mut self, corner: Corner, input: &CornerSample) -> Option<RoadEstimate> {
        // The estimate is stamped with the publish time of the sample that released it.
        let a = self.stage.push(&wire::measurement(input))?;
        Some(wire::road_estimate(corner, &a, input.t_ns))
    }

    fn finish(&mut self, corner: Corner, source_t_ns: u64, out: &mut dyn FnMut(RoadEstimate)) {
        self.stage
            .finish(&mut |a| out(wire::road_estimate(corner, &a, source_t_ns)));
    }

    fn source_t_ns(input: &CornerSample) -> u64 {
        input.t_ns
    }

    fn end_of_drive(&self, corner: Corner, input: &CornerSample) -> RoadEstimate {
        RoadEstimate::end_of_drive(corner, input.t_s, input.t_ns)
    }
}

/// Entry point of the `roadprof-observer` binary (and of `roadprof service observer`): parses
/// `argv` (program name first) and runs; returns the exit status.
pub fn cli_main<I: IntoIterator<Item = String>>(argv: I) -> i32 {
    corner_service_main::<ObserverCorner>(argv)
}
