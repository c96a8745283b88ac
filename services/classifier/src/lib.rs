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
//! (`t_ns − source_t_ns` = end-to-end latency). An end-of-drive marker flushes the look-ahead
//! and is passed on. Live settings (`classifier.<method>.<name>`) rebuild the classifiers
//! between two samples after flushing their held-back outputs.
//!
//! Exit status: 0 = stopped by SIGINT/SIGTERM; 1 = iceoryx2 failure; 2 = configuration error.

use std::collections::VecDeque;

use clap::Parser;
use roadprof_estimator::methods::{MethodSettings, build_classifier};
use roadprof_estimator::pipeline::{ClassifierStage, Estimate};
use roadprof_estimator::vehicle::VehicleConfig;
use roadprof_proto::{
    Corner, MAX_CORNERS, RoadEstimate, RoadState, ServiceKind, SettingsRequest, SettingsResponse,
    estimate_flags, names,
};
use roadprof_service::live::LiveSettings;
use roadprof_service::stage::{Stage, StagePorts, run_stage};
use roadprof_service::{BootConfig, CommonArgs, Ipc, flow_of, log};

#[derive(Parser, Debug)]
#[command(
    name = "roadprof-classifier",
    version,
    about = "roadprof classifier service: ISO 8608 class per corner"
)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
}

/// Distance travelled, integrated over the states' (t, v).
#[derive(Debug, Clone, Copy, Default)]
struct Odometer {
    last: Option<(f64, f64)>,
    distance_m: f64,
}

impl Odometer {
    fn advance(&mut self, t_s: f64, v_mps: f64) -> f64 {
        if v_mps.is_finite() {
            if let Some((t0, v0)) = self.last
                && t_s > t0
            {
                self.distance_m += 0.5 * (v0 + v_mps) * (t_s - t0);
            }
            self.last = Some((t_s, v_mps));
        }
        self.distance_m
    }
}

/// One corner's classifier and the `seq`s of estimates whose state is held back.
struct CornerState {
    stage: ClassifierStage,
    pending: VecDeque<u64>,
    odometer: Odometer,
}

struct ClassifierService {
    vehicle: VehicleConfig,
    method: String,
    live: LiveSettings,
    corners: Vec<Option<CornerState>>,
    lag: usize,
}

impl ClassifierService {
    fn new(vehicle: VehicleConfig, method: &str, settings: MethodSettings) -> Result<Self, String> {
        let mut s = ClassifierService {
            vehicle,
            method: method.to_string(),
            live: LiveSettings::new("classifier", settings),
            corners: (0..MAX_CORNERS).map(|_| None).collect(),
            lag: 0,
        };
        for c in 0..MAX_CORNERS {
            let state = s.fresh(&s.live.settings.clone(), Odometer::default())?;
            s.lag = state.stage.lag_samples();
            s.corners[c] = Some(state);
        }
        Ok(s)
    }

    fn fresh(&self, settings: &MethodSettings, odometer: Odometer) -> Result<CornerState, String> {
        let classifier =
            build_classifier(&self.method, &self.vehicle, settings).map_err(|e| e.to_string())?;
        let stage = ClassifierStage::new(classifier);
        let pending = VecDeque::with_capacity(stage.lag_samples() + 2);
        Ok(CornerState {
            stage,
            pending,
            odometer,
        })
    }

    fn state_of(
        corner: Corner,
        seq: u64,
        e: &Estimate,
        odometer: &mut Odometer,
        source_t_ns: u64,
    ) -> RoadState {
        let distance = odometer.advance(e.t_s, e.v_mps);
        let mut s = RoadState::from_estimate(corner, e, distance, source_t_ns);
        s.seq = seq;
        s
    }

    fn flush(
        state: &mut CornerState,
        corner: Corner,
        source_t_ns: u64,
        out: &mut dyn FnMut(RoadState),
    ) {
        let CornerState {
            stage,
            pending,
            odometer,
        } = state;
        stage.finish(&mut |e| {
            if let Some(seq) = pending.pop_front() {
                out(Self::state_of(corner, seq, &e, odometer, source_t_ns));
            }
        });
        pending.clear();
    }
}

impl Stage for ClassifierService {
    type In = RoadEstimate;
    type Out = RoadState;

    fn push(&mut self, corner: Corner, input: &RoadEstimate, out: &mut dyn FnMut(RoadState)) {
        let c = corner.index();
        if input.is_end_of_drive() {
            let mut distance = 0.0;
            if let Some(state) = self.corners[c].as_mut() {
                Self::flush(state, corner, input.source_t_ns, out);
                distance = state.odometer.distance_m;
            }
            let mut marker =
                RoadState::end_of_drive(corner, input.t_s, distance, input.source_t_ns);
            marker.seq = input.seq;
            out(marker);
            match self.fresh(&self.live.settings.clone(), Odometer::default()) {
                Ok(s) => self.corners[c] = Some(s),
                Err(e) => log::error(&format!("cannot rebuild the classifier: {e}")),
            }
            return;
        }
        let Some(state) = self.corners[c].as_mut() else {
            return;
        };
        state.pending.push_back(input.seq);
        if let Some(e) = state.stage.push(&input.aligned())
            && let Some(seq) = state.pending.pop_front()
        {
            out(Self::state_of(
                corner,
                seq,
                &e,
                &mut state.odometer,
                input.source_t_ns,
            ));
        }
    }

    fn is_invalid(&self, input: &RoadEstimate) -> bool {
        input.flags & estimate_flags::VALID == 0 && !input.is_end_of_drive()
    }

    fn settings(
        &mut self,
        req: &SettingsRequest,
        out: &mut dyn FnMut(RoadState),
    ) -> SettingsResponse {
        let vehicle = self.vehicle.clone();
        let method = self.method.clone();
        let outcome = self.live.handle(req, |candidate| {
            build_classifier(&method, &vehicle, candidate)
                .map(|_| ())
                .map_err(|e| e.to_string())
        });
        if let Some(new_settings) = outcome.changed {
            for (c, corner) in Corner::ALL.iter().enumerate() {
                let mut odometer = Odometer::default();
                if let Some(state) = self.corners[c].as_mut() {
                    Self::flush(state, *corner, roadprof_service::clock::monotonic_ns(), out);
                    odometer = state.odometer;
                }
                match self.fresh(&new_settings, odometer) {
                    Ok(s) => {
                        self.lag = s.stage.lag_samples();
                        self.corners[c] = Some(s);
                    }
                    Err(e) => log::error(&format!("rebuild after a validated change failed: {e}")),
                }
            }
        }
        outcome.response
    }
}

/// Entry point of the `roadprof-classifier` binary (and of `roadprof service classifier`): parses
/// `argv` (program name first) and runs; returns the exit status.
pub fn cli_main<I: IntoIterator<Item = String>>(argv: I) -> i32 {
    roadprof_service::service_main("roadprof-classifier", argv, setup, |(config, service)| {
        run(&config, service)
    })
}

fn setup(args: &Args) -> Result<(BootConfig, ClassifierService), String> {
    let config = args.common.load().map_err(|e| e.to_string())?;
    let vehicle = config.vehicle().map_err(|e| e.to_string())?;
    let settings = config.method_settings().map_err(|e| e.to_string())?;
    let service = ClassifierService::new(vehicle, config.classifier_name(), settings)?;
    Ok((config, service))
}

fn run(config: &BootConfig, mut service: ClassifierService) -> Result<(), String> {
    let vid = &config.pipeline.vehicle_id;
    let ipc = Ipc::new(&config.iceoryx2, vid, "classifier").map_err(|e| e.to_string())?;
    log::info(&format!(
        "{} classifier for '{}' at {} Hz, look-ahead {} samples",
        service.method, service.vehicle.name, service.vehicle.sample_rate_hz, service.lag
    ));
    let (input, output) = (names::estimates(vid), names::states(vid));
    let ports = StagePorts {
        kind: ServiceKind::Classifier,
        input: &input,
        output: &output,
        corners: config.pipeline.corners,
        flow: flow_of(config),
    };
    run_stage(&ipc, &ports, &mut service).map_err(|e| e.to_string())?;
    log::info("stopped");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn odometer_integrates_trapezoids_and_skips_missing_speeds() {
        let mut o = Odometer::default();
        assert_eq!(o.advance(0.0, 10.0), 0.0);
        assert_eq!(o.advance(1.0, 20.0), 15.0);
        assert_eq!(o.advance(1.5, f64::NAN), 15.0);
        // The gap is bridged from the last valid (t, v).
        assert_eq!(o.advance(2.0, 20.0), 35.0);
    }
}
