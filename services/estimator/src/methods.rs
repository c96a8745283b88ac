//! The estimation methods by name, their settings, their designs (built once per vehicle and
//! shared by the corners of a car), and building a [`Pipeline`] from them.
//!
//! Observers: `kalman` (noise-robust, the default) and `paper` (the Youla–Kučera observer of
//! eqs. 3–17). Classifiers: `spatial` (slope-energy on a distance grid with change detection, the
//! default), `welch` (Welch PSD over a sliding spatial window + Gd(n0) fit) and `paper`
//! (eqs. 20–24). Any observer combines with any classifier.
//!
//! Settings are grouped by service, as in the live-settings JSON (docs/architecture.md):
//! `[observer.paper]`, `[observer.kalman]`, `[classifier.paper]`, `[classifier.spatial]`.

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::classify::{
    PaperClassifier, PaperClassifierSettings, SpatialClassifier, SpatialClassifierSettings,
    SpatialDesign, SpatialMode,
};
use crate::error::{EstimatorError, Result};
use crate::identify::arx_from_quarter_car;
use crate::observe::{
    AlignedObserver, KalmanDesign, KalmanObserver, KalmanSettings, PaperObserverSettings,
    SensorAlignment, SolutionStore, WheelRefitObserver, YkObserver,
};
use crate::pipeline::{Pipeline, RoadObserver, RoughnessClassifier};
use crate::vehicle::VehicleConfig;

/// A road observer, by its name in settings, on the command line and on the wire
/// (`kalman`, `paper`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ObserverMethod {
    /// The noise-robust Kalman road observer (the default: the best measured).
    #[default]
    Kalman,
    /// The paper's Youla–Kučera observer, eqs. (3)–(17).
    Paper,
}

/// A roughness classifier, by name (`spatial`, `welch`, `paper`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ClassifierMethod {
    /// Slope energy on a distance grid with change detection (the default: the best measured).
    #[default]
    Spatial,
    /// Welch PSD over a sliding spatial window and a Gd(n0) fit.
    Welch,
    /// The paper's classifier, eqs. (20)–(24).
    Paper,
}

impl ObserverMethod {
    /// Every observer, default first.
    pub const ALL: [ObserverMethod; 2] = [ObserverMethod::Kalman, ObserverMethod::Paper];

    /// The name (`kalman`, `paper`).
    pub fn name(self) -> &'static str {
        match self {
            ObserverMethod::Kalman => "kalman",
            ObserverMethod::Paper => "paper",
        }
    }

    /// The `[observer.<group>]` settings table this observer reads.
    pub fn settings_group(self) -> &'static str {
        self.name()
    }
}

impl ClassifierMethod {
    /// Every classifier, default first.
    pub const ALL: [ClassifierMethod; 3] = [
        ClassifierMethod::Spatial,
        ClassifierMethod::Welch,
        ClassifierMethod::Paper,
    ];

    /// The name (`spatial`, `welch`, `paper`).
    pub fn name(self) -> &'static str {
        match self {
            ClassifierMethod::Spatial => "spatial",
            ClassifierMethod::Welch => "welch",
            ClassifierMethod::Paper => "paper",
        }
    }

    /// The `[classifier.<group>]` settings table this classifier reads (`welch` is a mode of
    /// the spatial classifier and shares its table).
    pub fn settings_group(self) -> &'static str {
        match self {
            ClassifierMethod::Spatial | ClassifierMethod::Welch => "spatial",
            ClassifierMethod::Paper => "paper",
        }
    }
}

fn names_of<T: Copy>(all: &[T], name: fn(T) -> &'static str) -> String {
    all.iter().map(|m| name(*m)).collect::<Vec<_>>().join(", ")
}

impl std::str::FromStr for ObserverMethod {
    type Err = EstimatorError;

    fn from_str(s: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| EstimatorError::UnknownName {
                kind: "observer",
                name: s.to_string(),
                valid: names_of(&Self::ALL, Self::name),
            })
    }
}

impl std::str::FromStr for ClassifierMethod {
    type Err = EstimatorError;

    fn from_str(s: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| EstimatorError::UnknownName {
                kind: "classifier",
                name: s.to_string(),
                valid: names_of(&Self::ALL, Self::name),
            })
    }
}

impl std::fmt::Display for ObserverMethod {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::fmt::Display for ClassifierMethod {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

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
    /// These settings with the spatial classifier deciding as a replay or a map can and a live
    /// car cannot ([`crate::classify::SpatialClassifierSettings::smoothed`]).
    pub fn smoothed(mut self) -> MethodSettings {
        self.classifier.spatial = std::mem::take(&mut self.classifier.spatial).smoothed();
        self
    }

    /// Validates every group, naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        self.observer.paper.validate()?;
        self.observer.kalman.validate()?;
        self.classifier.paper.validate()?;
        self.classifier.spatial.validate()?;
        Ok(())
    }
}

/// An observer designed for one vehicle and its settings: what the corners of a car share.
///
/// Built once ([`ObserverDesign::new`]: the costly part, e.g. the Kalman observer's Riccati
/// solutions over speed); [`ObserverDesign::observer`] then starts any number of corners on it,
/// each with its own state.
#[derive(Clone)]
pub struct ObserverDesign {
    core: ObserverCore,
    /// The car's channels as recorded against the model's ([`VehicleConfig::sensors`]).
    sensors: SensorAlignment,
    /// The vehicle's sample rate, samples/s.
    sample_rate_hz: f64,
}

/// What an [`ObserverDesign`] holds of the method itself.
#[derive(Clone)]
enum ObserverCore {
    /// The Kalman observer's tables, shared by every corner.
    Kalman(Arc<KalmanDesign>),
    /// The paper's observer at rest: its coefficients are a few hundred bytes, so each corner
    /// starts from a copy.
    Paper(Box<YkObserver>),
}

impl ObserverDesign {
    /// Designs `method` for `vehicle`.
    ///
    /// The paper's observer needs an ARX model: the vehicle file's identified one, or else the
    /// exact discretisation of the nominal quarter car at nominal damping.
    pub fn new(
        method: ObserverMethod,
        vehicle: &VehicleConfig,
        settings: &MethodSettings,
    ) -> Result<ObserverDesign> {
        ObserverDesign::with_store(method, vehicle, settings, None)
    }

    /// [`ObserverDesign::new`], the Kalman observer's Riccati solutions kept in `store`
    /// ([`KalmanDesign::with_store`]; the paper's observer has nothing to keep).
    pub fn with_store(
        method: ObserverMethod,
        vehicle: &VehicleConfig,
        settings: &MethodSettings,
        store: Option<&dyn SolutionStore>,
    ) -> Result<ObserverDesign> {
        // Before the costly part: a bad `[sensors]` table is named at once.
        vehicle.sensors.validate()?;
        let core = match method {
            ObserverMethod::Paper => {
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
                let observer = YkObserver::new(&model, &settings.observer.paper)?;
                ObserverCore::Paper(Box::new(observer))
            }
            ObserverMethod::Kalman => ObserverCore::Kalman(Arc::new(KalmanDesign::with_store(
                vehicle,
                &settings.observer.kalman,
                store,
            )?)),
        };
        Ok(ObserverDesign {
            core,
            sensors: vehicle.sensors,
            sample_rate_hz: vehicle.sample_rate_hz,
        })
    }

    /// The method designed.
    pub fn method(&self) -> ObserverMethod {
        match self.core {
            ObserverCore::Kalman(_) => ObserverMethod::Kalman,
            ObserverCore::Paper(_) => ObserverMethod::Paper,
        }
    }

    /// One corner on this design, its state fresh, fed through the car's sensor alignment
    /// where it has one.
    pub fn observer(&self) -> Box<dyn RoadObserver> {
        let observer = self.method_observer();
        if self.sensors.is_identity() {
            return observer;
        }
        Box::new(AlignedObserver::new(
            observer,
            self.sensors,
            self.sample_rate_hz,
        ))
    }

    /// One corner of the method itself, reading the channels as they come.
    fn method_observer(&self) -> Box<dyn RoadObserver> {
        match &self.core {
            ObserverCore::Kalman(d) => {
                let corner = KalmanObserver::from_design(Arc::clone(d));
                if d.settings().wheel_refit.enabled {
                    // A worker thread that cannot start leaves the corner on its calibrated
                    // wheel, which is what the observer was before refits existed.
                    match WheelRefitObserver::new(corner.clone()) {
                        Ok(refit) => Box::new(refit),
                        Err(_) => Box::new(corner),
                    }
                } else {
                    Box::new(corner)
                }
            }
            ObserverCore::Paper(at_rest) => at_rest.clone(),
        }
    }
}

/// A classifier designed for one vehicle and its settings: what the corners of a car share
/// (see [`ObserverDesign`]).
#[derive(Clone)]
pub enum ClassifierDesign {
    /// The spatial classifier's octave bank and sizes (`spatial` and `welch`), shared by every
    /// corner.
    Spatial(Arc<SpatialDesign>),
    /// The paper's classifier at rest: its coefficients are a handful of sizes, so each corner
    /// starts from a copy.
    Paper(Box<PaperClassifier>),
}

impl ClassifierDesign {
    /// Designs `method` for `vehicle`.
    pub fn new(
        method: ClassifierMethod,
        vehicle: &VehicleConfig,
        settings: &MethodSettings,
    ) -> Result<ClassifierDesign> {
        ClassifierDesign::for_observer(method, vehicle, settings, None)
    }

    /// [`ClassifierDesign::new`] for the road estimate of `observer`: with the Kalman
    /// observer, the spatial classifier divides out the share of each octave's road power the
    /// filter and smoother pass at each speed ([`KalmanDesign::road_power_share`]), so the
    /// fitted spectrum is the road's, not the estimate's.
    pub fn for_observer(
        method: ClassifierMethod,
        vehicle: &VehicleConfig,
        settings: &MethodSettings,
        observer: Option<&ObserverDesign>,
    ) -> Result<ClassifierDesign> {
        let fs = vehicle.sample_rate_hz;
        match method {
            ClassifierMethod::Paper => {
                let mut s = settings.classifier.paper;
                s.road_scale = vehicle.road_scale;
                Ok(ClassifierDesign::Paper(Box::new(PaperClassifier::new(
                    s, fs,
                )?)))
            }
            ClassifierMethod::Spatial | ClassifierMethod::Welch => {
                let mut s = settings.classifier.spatial.clone();
                s.road_scale = vehicle.road_scale;
                s.body_mode_hz = vehicle.quarter_car.natural_frequencies_hz().0;
                s.mode = if method == ClassifierMethod::Welch {
                    SpatialMode::Welch
                } else {
                    SpatialMode::SlopeEnergy
                };
                let design = match observer.map(|o| &o.core) {
                    Some(ObserverCore::Kalman(k)) => SpatialDesign::with_observer_pass(
                        &s,
                        fs,
                        &|lo, hi, v| k.road_power_share(lo, hi, v),
                        &|f, v| k.noise_psd(f, v),
                    )?,
                    _ => SpatialDesign::new(&s, fs)?,
                };
                Ok(ClassifierDesign::Spatial(Arc::new(design)))
            }
        }
    }

    /// [`ClassifierDesign::for_observer`] for the estimate of an `observer` designed elsewhere
    /// (another process): its design is only read here, for what it passes of the road, through
    /// `store` (the one the observer's own process keeps its solutions in, so one of the two
    /// solves it). The paper's classifier needs none of it.
    pub fn after_observer(
        method: ClassifierMethod,
        observer: ObserverMethod,
        vehicle: &VehicleConfig,
        settings: &MethodSettings,
        store: Option<&dyn SolutionStore>,
    ) -> Result<ClassifierDesign> {
        let observer = match method {
            ClassifierMethod::Paper => None,
            ClassifierMethod::Spatial | ClassifierMethod::Welch => Some(
                ObserverDesign::with_store(observer, vehicle, settings, store)?,
            ),
        };
        ClassifierDesign::for_observer(method, vehicle, settings, observer.as_ref())
    }

    /// One corner on this design, its state fresh.
    pub fn classifier(&self) -> Box<dyn RoughnessClassifier> {
        match self {
            ClassifierDesign::Spatial(d) => Box::new(SpatialClassifier::from_design(Arc::clone(d))),
            ClassifierDesign::Paper(at_rest) => at_rest.clone(),
        }
    }
}

/// Builds `method` for `vehicle`: one corner on a design of its own (see [`ObserverDesign`]).
pub fn build_observer(
    method: ObserverMethod,
    vehicle: &VehicleConfig,
    settings: &MethodSettings,
) -> Result<Box<dyn RoadObserver>> {
    Ok(ObserverDesign::new(method, vehicle, settings)?.observer())
}

/// Observer and classifier designs, chained (the classifier designed for that observer's
/// estimate, see [`ClassifierDesign::for_observer`]): what the corners of a car share.
pub struct PipelineDesign {
    observer: ObserverDesign,
    classifier: ClassifierDesign,
}

impl PipelineDesign {
    /// Designs `observer` and `classifier` for `vehicle`.
    pub fn new(
        observer: ObserverMethod,
        classifier: ClassifierMethod,
        vehicle: &VehicleConfig,
        settings: &MethodSettings,
    ) -> Result<PipelineDesign> {
        let observer = ObserverDesign::new(observer, vehicle, settings)?;
        let classifier =
            ClassifierDesign::for_observer(classifier, vehicle, settings, Some(&observer))?;
        Ok(PipelineDesign {
            observer,
            classifier,
        })
    }

    /// One corner's pipeline on these designs, its state fresh.
    pub fn pipeline(&self) -> Pipeline {
        Pipeline::new(self.observer.observer(), self.classifier.classifier())
    }
}

/// One pipeline on designs of its own ([`PipelineDesign::new`], then
/// [`PipelineDesign::pipeline`]).
pub fn build_pipeline(
    observer: ObserverMethod,
    classifier: ClassifierMethod,
    vehicle: &VehicleConfig,
    settings: &MethodSettings,
) -> Result<Pipeline> {
    Ok(PipelineDesign::new(observer, classifier, vehicle, settings)?.pipeline())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_through_text_and_serde() {
        use serde::de::IntoDeserializer;
        use serde::de::value::{Error as DeError, StrDeserializer};
        fn from_serde<'de, T: Deserialize<'de>>(name: &'de str) -> Option<T> {
            let d: StrDeserializer<'de, DeError> = name.into_deserializer();
            T::deserialize(d).ok()
        }
        for m in ObserverMethod::ALL {
            assert_eq!(m.name().parse::<ObserverMethod>().ok(), Some(m));
            assert_eq!(from_serde::<ObserverMethod>(m.name()), Some(m));
        }
        for m in ClassifierMethod::ALL {
            assert_eq!(m.to_string().parse::<ClassifierMethod>().ok(), Some(m));
            assert_eq!(from_serde::<ClassifierMethod>(m.name()), Some(m));
        }
        assert_eq!(from_serde::<ObserverMethod>("Kalman"), None);
        assert_eq!(ObserverMethod::default(), ObserverMethod::ALL[0]);
        assert_eq!(ClassifierMethod::default(), ClassifierMethod::ALL[0]);
        assert_eq!(ClassifierMethod::Welch.settings_group(), "spatial");
    }

    #[test]
    fn an_unknown_name_lists_the_valid_ones() {
        let e = "kalmann".parse::<ObserverMethod>().unwrap_err().to_string();
        assert!(e.contains("kalmann") && e.contains("kalman, paper"), "{e}");
        let e = "fft".parse::<ClassifierMethod>().unwrap_err().to_string();
        assert!(e.contains("spatial, welch, paper"), "{e}");
    }
}
