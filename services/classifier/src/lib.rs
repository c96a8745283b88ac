//! `roadprof-classifier`: subscribes to `roadprof/<vehicle>/estimates`, runs the core's
//! roughness classifier per corner and publishes `RoadState`s on `roadprof/<vehicle>/states`.
//!
//! ```text
//! roadprof-classifier [--config roadprof.toml] [--vehicle-id ID] [--vehicle V] [--lossless]
//! ```
//!
//! Per corner it runs exactly the core's `ClassifierStage` on the `AlignedRoad` rebuilt
//! bit for bit from each estimate, so its states are `roadprof replay`'s rows. States carry
//! the `seq` of the sample they describe, the distance driven by the corner (trapezoidal
//! integral of the speed) and the acquisition publish time of the sample that triggered them
//! (`t_ns − source_t_ns` = end-to-end latency). Everything around the stage — `seq` pairing,
//! end of drive, live settings, entry and exit — is the shared per-corner adapter of
//! `roadprof_service::adapter`; a settings change keeps the distance driven.
//!
//! Exit status: 0 = stopped by SIGINT/SIGTERM; 1 = iceoryx2 failure; 2 = configuration error.

use roadprof_estimator::EstimatorError;
use roadprof_estimator::classify::Odometer;
use roadprof_estimator::methods::{
    ClassifierDesign, ClassifierMethod, MethodSettings, ObserverMethod,
};
use roadprof_estimator::observe::SolutionStore;
use roadprof_estimator::pipeline::{ClassifierStage, Estimate};
use roadprof_estimator::vehicle::VehicleConfig;
use roadprof_proto::{Corner, RoadEstimate, RoadState, ServiceKind, estimate_flags, names};
use roadprof_service::adapter::{CornerStage, corner_service_main};
use roadprof_service::wire;
use roadprof_service::{BootConfig, ConfigError};

/// What the classifier service runs: its method, and the method of the observer that feeds it
/// (the spatial classifier divides out the share of the road's power that observer passes, as
/// the offline pipeline does).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClassifierSetup {
    /// The classifier.
    pub classifier: ClassifierMethod,
    /// The observer upstream.
    pub observer: ObserverMethod,
}

impl std::fmt::Display for ClassifierSetup {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} (after the {} observer)",
            self.classifier, self.observer
        )
    }
}

/// One corner of the classifier service: the core's classifier stage and the distance driven.
pub struct ClassifierCorner {
    stage: ClassifierStage,
    odometer: Odometer,
}

fn state_of(corner: Corner, e: &Estimate, odometer: &mut Odometer, source_t_ns: u64) -> RoadState {
    let distance = odometer.advance(e.t_s, e.v_mps);
    wire::road_state(corner, e, distance, source_t_ns)
}

impl CornerStage for ClassifierCorner {
    type In = RoadEstimate;
    type Out = RoadState;
    type Method = ClassifierSetup;
    type Design = ClassifierDesign;

    const KIND: ServiceKind = ServiceKind::Classifier;
    const PROGRAM: &'static str = "roadprof-classifier";
    const ABOUT: &'static str = "roadprof classifier service: ISO 8608 class per corner";

    fn topics(vehicle: &str) -> (String, String) {
        (names::estimates(vehicle), names::states(vehicle))
    }

    fn method(config: &BootConfig) -> Result<ClassifierSetup, ConfigError> {
        Ok(ClassifierSetup {
            classifier: config.classifier_method()?,
            observer: config.observer_method()?,
        })
    }

    fn design(
        setup: ClassifierSetup,
        vehicle: &VehicleConfig,
        settings: &MethodSettings,
        store: Option<&dyn SolutionStore>,
    ) -> Result<ClassifierDesign, EstimatorError> {
        ClassifierDesign::after_observer(setup.classifier, setup.observer, vehicle, settings, store)
    }

    fn build(design: &ClassifierDesign) -> Self {
        ClassifierCorner {
            stage: ClassifierStage::new(design.classifier()),
            odometer: Odometer::default(),
        }
    }

    fn lag_samples(&self) -> usize {
        self.stage.lag_samples()
    }

    fn is_invalid(input: &RoadEstimate) -> bool {
        input.flags & estimate_flags::VALID == 0 && !input.is_end_of_drive()
    }

    fn push(&mut self, corner: Corner, input: &RoadEstimate) -> Option<RoadState> {
        let e = self.stage.push(&wire::aligned_road(input))?;
        Some(state_of(corner, &e, &mut self.odometer, input.source_t_ns))
    }

    fn finish(&mut self, corner: Corner, source_t_ns: u64, out: &mut dyn FnMut(RoadState)) {
        let odometer = &mut self.odometer;
        self.stage
            .finish(&mut |e| out(state_of(corner, &e, odometer, source_t_ns)));
    }

    fn source_t_ns(input: &RoadEstimate) -> u64 {
        input.source_t_ns
    }

    fn end_of_drive(&self, corner: Corner, input: &RoadEstimate) -> RoadState {
        RoadState::end_of_drive(
            corner,
            input.t_s,
            self.odometer.distance_m(),
            input.source_t_ns,
        )
    }

    fn carry_over(&mut self, old: &Self) {
        // The car has driven as far as it has, whatever the classifier's settings.
        self.odometer = old.odometer;
    }
}

/// Entry point of the `roadprof-classifier` binary (and of `roadprof service classifier`):
/// parses `argv` (program name first) and runs; returns the exit status.
pub fn cli_main<I: IntoIterator<Item = String>>(argv: I) -> i32 {
    corner_service_main::<ClassifierCorner>(argv)
}
