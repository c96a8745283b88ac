//! `roadprof-observer`: subscribes to `roadprof/<vehicle>/samples`, runs the core's road
//! observer per corner and publishes `RoadEstimate`s on `roadprof/<vehicle>/estimates`.
//!
//! ```text
//! roadprof-observer [--config roadprof.toml] [--vehicle-id ID] [--vehicle V] [--lossless]
//! ```
//!
//! Per corner it runs exactly the core's `ObserverStage` (the offline pipeline's first half),
//! so the estimates are those of `roadprof replay` bit for bit. Each estimate carries the `seq`
//! of the sample it describes (the stage's look-ahead delays outputs by a fixed number of
//! samples; a small queue pairs them up), so a gap in the samples — or a restart of this
//! service — shows downstream as the same `seq` gap. An end-of-drive marker flushes the
//! look-ahead, is passed on, and the corner starts afresh. Live settings
//! (`observer.<method>.<name>`) rebuild every corner's observer between two samples after
//! flushing the old one's held-back outputs (the state restarts: the new coefficients would
//! not fit the old state).
//!
//! Exit status: 0 = stopped by SIGINT/SIGTERM; 1 = iceoryx2 failure; 2 = configuration error.

use std::collections::VecDeque;

use clap::Parser;
use roadprof_estimator::methods::{MethodSettings, build_observer};
use roadprof_estimator::pipeline::ObserverStage;
use roadprof_estimator::vehicle::VehicleConfig;
use roadprof_proto::{
    Corner, CornerSample, MAX_CORNERS, RoadEstimate, ServiceKind, SettingsRequest,
    SettingsResponse, names,
};
use roadprof_service::live::LiveSettings;
use roadprof_service::stage::{Stage, StagePorts, run_stage};
use roadprof_service::{BootConfig, CommonArgs, Ipc, flow_of, log};

#[derive(Parser, Debug)]
#[command(
    name = "roadprof-observer",
    version,
    about = "roadprof observer service: road height per corner"
)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
}

/// One corner's observer and the samples whose estimate is still held back.
struct CornerState {
    stage: ObserverStage,
    /// `seq` of every sample pushed whose output has not come out yet.
    pending: VecDeque<u64>,
}

/// The observer service's per-corner state.
struct ObserverService {
    vehicle: VehicleConfig,
    method: String,
    live: LiveSettings,
    corners: Vec<Option<CornerState>>,
    lag: usize,
}

impl ObserverService {
    fn new(vehicle: VehicleConfig, method: &str, settings: MethodSettings) -> Result<Self, String> {
        let mut s = ObserverService {
            vehicle,
            method: method.to_string(),
            live: LiveSettings::new("observer", settings),
            corners: (0..MAX_CORNERS).map(|_| None).collect(),
            lag: 0,
        };
        for c in 0..MAX_CORNERS {
            let state = s.fresh(&s.live.settings.clone())?;
            s.lag = state.stage.lag_samples();
            s.corners[c] = Some(state);
        }
        Ok(s)
    }

    fn fresh(&self, settings: &MethodSettings) -> Result<CornerState, String> {
        let observer =
            build_observer(&self.method, &self.vehicle, settings).map_err(|e| e.to_string())?;
        let stage = ObserverStage::new(observer);
        let pending = VecDeque::with_capacity(stage.lag_samples() + 2);
        Ok(CornerState { stage, pending })
    }

    /// Emits every held-back output of `corner`, in order.
    fn flush(
        state: &mut CornerState,
        corner: Corner,
        source_t_ns: u64,
        out: &mut dyn FnMut(RoadEstimate),
    ) {
        let pending = &mut state.pending;
        state.stage.finish(&mut |a| {
            if let Some(seq) = pending.pop_front() {
                let mut e = RoadEstimate::from_aligned(corner, &a, source_t_ns);
                e.seq = seq;
                out(e);
            }
        });
        pending.clear();
    }
}

impl Stage for ObserverService {
    type In = CornerSample;
    type Out = RoadEstimate;

    fn push(&mut self, corner: Corner, input: &CornerSample, out: &mut dyn FnMut(RoadEstimate)) {
        let c = corner.index();
        if input.is_end_of_drive() {
            if let Some(state) = self.corners[c].as_mut() {
                Self::flush(state, corner, input.t_ns, out);
            }
            let mut marker = RoadEstimate::end_of_drive(corner, input.t_s, input.t_ns);
            marker.seq = input.seq;
            out(marker);
            // The next drive starts from a fresh observer, as a new offline replay would.
            match self.fresh(&self.live.settings.clone()) {
                Ok(s) => self.corners[c] = Some(s),
                Err(e) => log::error(&format!("cannot rebuild the observer: {e}")),
            }
            return;
        }
        let Some(state) = self.corners[c].as_mut() else {
            return;
        };
        state.pending.push_back(input.seq);
        if let Some(a) = state.stage.push(&input.measurement())
            && let Some(seq) = state.pending.pop_front()
        {
            let mut e = RoadEstimate::from_aligned(corner, &a, input.t_ns);
            e.seq = seq;
            out(e);
        }
    }

    fn is_invalid(&self, input: &CornerSample) -> bool {
        input.invalid != 0
    }

    fn settings(
        &mut self,
        req: &SettingsRequest,
        out: &mut dyn FnMut(RoadEstimate),
    ) -> SettingsResponse {
        let vehicle = self.vehicle.clone();
        let method = self.method.clone();
        let outcome = self.live.handle(req, |candidate| {
            build_observer(&method, &vehicle, candidate)
                .map(|_| ())
                .map_err(|e| e.to_string())
        });
        if let Some(new_settings) = outcome.changed {
            for (c, corner) in Corner::ALL.iter().enumerate() {
                if let Some(state) = self.corners[c].as_mut() {
                    Self::flush(state, *corner, roadprof_service::clock::monotonic_ns(), out);
                }
                match self.fresh(&new_settings) {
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

/// Entry point of the `roadprof-observer` binary (and of `roadprof service observer`): parses
/// `argv` (program name first) and runs; returns the exit status.
pub fn cli_main<I: IntoIterator<Item = String>>(argv: I) -> i32 {
    roadprof_service::service_main("roadprof-observer", argv, setup, |(config, service)| {
        run(&config, service)
    })
}

fn setup(args: &Args) -> Result<(BootConfig, ObserverService), String> {
    let config = args.common.load().map_err(|e| e.to_string())?;
    let vehicle = config.vehicle().map_err(|e| e.to_string())?;
    let settings = config.method_settings().map_err(|e| e.to_string())?;
    let service = ObserverService::new(vehicle, config.observer_name(), settings)?;
    Ok((config, service))
}

fn run(config: &BootConfig, mut service: ObserverService) -> Result<(), String> {
    let vid = &config.pipeline.vehicle_id;
    let ipc = Ipc::new(&config.iceoryx2, vid, "observer").map_err(|e| e.to_string())?;
    log::info(&format!(
        "{} observer for '{}' at {} Hz, look-ahead {} samples",
        service.method, service.vehicle.name, service.vehicle.sample_rate_hz, service.lag
    ));
    let (input, output) = (names::samples(vid), names::estimates(vid));
    let ports = StagePorts {
        kind: ServiceKind::Observer,
        input: &input,
        output: &output,
        corners: config.pipeline.corners,
        flow: flow_of(config),
    };
    run_stage(&ipc, &ports, &mut service).map_err(|e| e.to_string())?;
    log::info("stopped");
    Ok(())
}
