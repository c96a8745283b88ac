//! The estimation methods by name, their settings, and building a [`Pipeline`] from them.
//!
//! Observers: `kalman` (noise-robust, the default) and `paper` (the Youla–Kučera observer of
//! eqs. 3–17). Classifiers: `spatial` (slope-energy on a distance grid with change detection, the
//! default), `welch` (Welch PSD over a sliding spatial window + Gd(n0) fit) and `paper`
//! (eqs. 20–24). Any observer combines with any classifier.
//!
//! Settings are grouped by service, as in the live-settings JSON (docs/architecture.md):
//! `[observer.paper]`, `[observer.kalman]`, `[classifier.paper]`, `[classifier.spatial]`.

use serde::{Deserialize, Serialize};

use crate::arx::arx_from_quarter_car;
use crate::error::{EstimatorError, Result};
use crate::kalman::{KalmanObserver, KalmanSettings};
use crate::paper_classifier::{PaperClassifier, PaperClassifierSettings};
use crate::pipeline::{Pipeline, RoadObserver, RoughnessClassifier};
use crate::spatial_classifier::{SpatialClassifier, SpatialClassifierSettings, SpatialMode};
use crate::vehicle::VehicleConfig;
use crate::yk_observer::{PaperObserverSettings, YkObserver};

/// Observer names, default first.
pub const OBSERVER_NAMES: [&str; 2] = ["kalman", "paper"];
/// Classifier names, default first.
pub const CLASSIFIER_NAMES: [&str; 3] = ["spatial", "welch", "paper"];
/// The observer used when none is named: the best measured.
pub const DEFAULT_OBSERVER: &str = OBSERVER_NAMES[0];
/// The classifier used when none is named: the best measured.
pub const DEFAULT_CLASSIFIER: &str = CLASSIFIER_NAMES[0];

/// Settings of every observer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct ObserverSettingsGroup {
    /// The paper's Youla–Kučera observer.
    pub paper: PaperObserverSettings,
    /// The Kalman road observer.
    pub kalman: KalmanSettings,
}

/// Settings of every classifier.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct ClassifierSettingsGroup {
    /// The paper's frequency/amplitude/threshold classifier.
    pub paper: PaperClassifierSettings,
    /// The spatial-domain classifiers (`spatial` and `welch`).
    pub spatial: SpatialClassifierSettings,
}

/// All method settings (the `--config` file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct MethodSettings {
    /// Observer settings.
    pub observer: ObserverSettingsGroup,
    /// Classifier settings.
    pub classifier: ClassifierSettingsGroup,
}

impl MethodSettings {
    /// Validates every group, naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        self.observer.paper.validate()?;
        self.observer.kalman.validate()?;
        self.classifier.paper.validate()?;
        self.classifier.spatial.validate()?;
        Ok(())
    }
}

fn unknown(kind: &'static str, name: &str, valid: &[&str]) -> EstimatorError {
    EstimatorError::UnknownName {
        kind,
        name: name.to_string(),
        valid: valid.join(", "),
    }
}

/// Checks both names, listing the valid ones on failure.
pub fn check_names(observer: &str, classifier: &str) -> Result<()> {
    if !OBSERVER_NAMES.contains(&observer) {
        return Err(unknown("observer", observer, &OBSERVER_NAMES));
    }
    if !CLASSIFIER_NAMES.contains(&classifier) {
        return Err(unknown("classifier", classifier, &CLASSIFIER_NAMES));
    }
    Ok(())
}

/// Builds the named observer for `vehicle`.
///
/// The paper's observer needs an ARX model: the vehicle file's identified one, or else the exact
/// discretisation of the nominal quarter car at nominal damping.
pub fn build_observer(
    name: &str,
    vehicle: &VehicleConfig,
    settings: &MethodSettings,
) -> Result<Box<dyn RoadObserver>> {
    match name {
        "paper" => {
            let model = match &vehicle.arx {
                Some(m)
                    if (m.sample_rate_hz - vehicle.sample_rate_hz).abs()
                        > 1e-6 * vehicle.sample_rate_hz =>
                {
                    return Err(EstimatorError::OutOfRange {
                        name: "arx.sample_rate_hz",
                        value: m.sample_rate_hz,
                        expected: "the drive's sample rate: identify the car from a drive at the rate it will run at",
                    });
                }
                Some(m) => m.clone(),
                None => arx_from_quarter_car(
                    &vehicle.quarter_car,
                    vehicle.quarter_car.c_nominal_ns_per_m,
                    vehicle.sample_rate_hz,
                    Default::default(),
                )?,
            };
            Ok(Box::new(YkObserver::new(&model, &settings.observer.paper)?))
        }
        "kalman" => Ok(Box::new(KalmanObserver::new(
            vehicle,
            &settings.observer.kalman,
        )?)),
        other => Err(unknown("observer", other, &OBSERVER_NAMES)),
    }
}

/// Builds the named classifier for `vehicle`.
pub fn build_classifier(
    name: &str,
    vehicle: &VehicleConfig,
    settings: &MethodSettings,
) -> Result<Box<dyn RoughnessClassifier>> {
    let fs = vehicle.sample_rate_hz;
    match name {
        "paper" => {
            let mut s = settings.classifier.paper;
            s.road_scale = vehicle.road_scale;
            Ok(Box::new(PaperClassifier::new(s, fs)?))
        }
        "spatial" | "welch" => {
            let mut s = settings.classifier.spatial.clone();
            s.road_scale = vehicle.road_scale;
            s.mode = if name == "welch" {
                SpatialMode::Welch
            } else {
                SpatialMode::SlopeEnergy
            };
            Ok(Box::new(SpatialClassifier::new(&s, fs)?))
        }
        other => Err(unknown("classifier", other, &CLASSIFIER_NAMES)),
    }
}

/// Observer and classifier by name, chained.
pub fn build_pipeline(
    observer: &str,
    classifier: &str,
    vehicle: &VehicleConfig,
    settings: &MethodSettings,
) -> Result<Pipeline> {
    check_names(observer, classifier)?;
    Ok(Pipeline::new(
        build_observer(observer, vehicle, settings)?,
        build_classifier(classifier, vehicle, settings)?,
    ))
}
