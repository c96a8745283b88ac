//! The per-corner service adapter: everything a processing service (observer, classifier) does
//! around the core stage it runs per corner.
//!
//! A service supplies a [`CornerStage`]: how to design its core stage from the method, the
//! vehicle and the settings, how to start one corner on that design, how one input becomes
//! (perhaps later) one output, and its end-of-drive marker. [`CornerAdapter`] does the rest, the
//! same way for both services:
//!
//! - **One design, every corner**: the design (the costly part: the Kalman observer's Riccati
//!   solutions, the spatial classifier's filter bank) is built once and shared by the corners;
//!   each corner's stage holds only its own state.
//!
//! - **`seq` pairing**: a stage with look-ahead releases the output of an earlier input; a small
//!   queue per corner gives each output the `seq` of the input it describes, so a gap upstream
//!   stays the same gap downstream.
//! - **End of drive**: the marker flushes the look-ahead, is passed on with its `seq`, and the
//!   corner starts afresh on the same design (as a new offline replay would).
//! - **Live settings**: a request is validated completely and the design built from the result
//!   ([`crate::live`]) before anything changes; then every corner is flushed and started once on
//!   the new design, between two samples, keeping what the stage says survives a rebuild
//!   ([`CornerStage::carry_over`]).
//! - **Entry and exit**: [`corner_service_main`] parses the common options, loads the boot
//!   configuration, builds, runs the WaitSet loop of [`crate::stage`] on the service's topics and
//!   maps errors to exit statuses ([`crate::service_main`]).

use std::collections::VecDeque;
use std::fmt::Display;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::thread::JoinHandle;

use roadprof_estimator::EstimatorError;
use roadprof_estimator::methods::MethodSettings;
use roadprof_estimator::observe::SolutionStore;
use roadprof_estimator::vehicle::VehicleConfig;
use roadprof_proto::{Corner, MAX_CORNERS, ServiceKind, SettingsRequest, SettingsResponse};

use crate::config::{BootConfig, ConfigError};
use crate::design_cache::FileSolutionStore;
use crate::error::ServiceError;
use crate::ipc::{Ipc, Message};
use crate::live::{Begun, LiveSettings, Outcome, PendingChange};
use crate::stage::{SettingsAnswer, Stage, StagePorts, Stopped, run_stage};
use crate::{CommonArgs, Ended, flow_of, log};

/// What one per-corner service does with one corner's messages; the rest is [`CornerAdapter`].
pub trait CornerStage: Sized {
    /// Input message.
    type In: Message;
    /// Output message.
    type Out: Message;
    /// The method kind the service runs (e.g. `ObserverMethod`).
    type Method: Copy + Display + Send + 'static;
    /// What the corners share: the stage designed for the method, vehicle and settings (e.g.
    /// `ObserverDesign`). A settings change designs it on a thread of its own.
    type Design: Send + 'static;

    /// The service (heartbeats, settings service name, node name).
    const KIND: ServiceKind;
    /// Program name for `--help` and log lines (`roadprof-observer`).
    const PROGRAM: &'static str;
    /// One-line description for `--help`.
    const ABOUT: &'static str;

    /// Input and output service names for `vehicle`.
    fn topics(vehicle: &str) -> (String, String);
    /// The method the boot configuration selects.
    fn method(config: &BootConfig) -> Result<Self::Method, ConfigError>;
    /// Designs the stage for every corner (validating what the settings leave to it), keeping
    /// what is costly to solve in `store` when there is one.
    fn design(
        method: Self::Method,
        vehicle: &VehicleConfig,
        settings: &MethodSettings,
        store: Option<&dyn SolutionStore>,
    ) -> Result<Self::Design, EstimatorError>;
    /// Starts one corner's stage on `design` (state fresh).
    fn build(design: &Self::Design) -> Self;
    /// Look-ahead, samples.
    fn lag_samples(&self) -> usize;
    /// True when the input carries a missing/invalid observation (counted in heartbeats).
    fn is_invalid(input: &Self::In) -> bool;
    /// Feeds one input that is not an end-of-drive marker; returns the output released by the
    /// core, if any (its `seq` is set by the adapter).
    fn push(&mut self, corner: Corner, input: &Self::In) -> Option<Self::Out>;
    /// Emits every held-back output, in order, stamped with `source_t_ns`.
    fn finish(&mut self, corner: Corner, source_t_ns: u64, out: &mut dyn FnMut(Self::Out));
    /// The acquisition publish time to stamp on the outputs flushed by the marker `input`.
    fn source_t_ns(input: &Self::In) -> u64;
    /// The marker passed on for the end-of-drive marker `input`, after `self` was flushed.
    fn end_of_drive(&self, corner: Corner, input: &Self::In) -> Self::Out;
    /// Takes over what survives a settings rebuild from the stage it replaces (default: nothing,
    /// the new coefficients would not fit the old state).
    fn carry_over(&mut self, _old: &Self) {}
}

/// One corner: its stage and the `seq`s of the inputs whose outputs are still held back.
struct Slot<S> {
    stage: S,
    pending: VecDeque<u64>,
}

impl<S: CornerStage> Slot<S> {
    fn new(stage: S) -> Self {
        // Allocated once per build; per sample the queue never grows past the look-ahead.
        let pending = VecDeque::with_capacity(stage.lag_samples() + 2);
        Slot { stage, pending }
    }

    /// Emits every held-back output with its input's `seq`.
    fn flush(&mut self, corner: Corner, source_t_ns: u64, out: &mut dyn FnMut(S::Out)) {
        let pending = &mut self.pending;
        self.stage.finish(corner, source_t_ns, &mut |mut o| {
            if let Some(seq) = pending.pop_front() {
                o.set_seq(seq);
                out(o);
            }
        });
        pending.clear();
    }
}

/// A per-corner service: [`CornerStage`] `S` on every corner, one design shared, with `seq`
/// pairing, end of drive, and atomic live settings. Implements [`Stage`] for [`run_stage`].
pub struct CornerAdapter<S: CornerStage> {
    method: S::Method,
    vehicle: VehicleConfig,
    live: LiveSettings<S::Design>,
    /// The design every corner's stage runs on.
    design: S::Design,
    corners: Vec<Slot<S>>,
    rebuilds: u64,
    /// Where designs are kept between starts (the observer's Riccati solutions).
    store: Option<Arc<FileSolutionStore>>,
    /// A settings change being designed off the sample path.
    rebuild: Option<Rebuild<S::Design>>,
}

/// A validated settings change and the thread designing it.
struct Rebuild<D> {
    change: PendingChange,
    worker: JoinHandle<Result<D, String>>,
}

fn as_store(store: &Option<Arc<FileSolutionStore>>) -> Option<&dyn SolutionStore> {
    store.as_deref().map(|s| s as &dyn SolutionStore)
}

impl<S: CornerStage> CornerAdapter<S> {
    /// Designs `method` from `settings` (validated first) and starts every corner on it.
    pub fn new(
        method: S::Method,
        vehicle: VehicleConfig,
        settings: MethodSettings,
    ) -> Result<Self, ServiceError> {
        CornerAdapter::with_design_cache(method, vehicle, settings, None)
    }

    /// [`CornerAdapter::new`], with the designs (the first and every rebuild) kept in `store`.
    pub fn with_design_cache(
        method: S::Method,
        vehicle: VehicleConfig,
        settings: MethodSettings,
        store: Option<FileSolutionStore>,
    ) -> Result<Self, ServiceError> {
        let stage = S::KIND.name();
        settings
            .validate()
            .map_err(|source| ServiceError::Method { stage, source })?;
        let store = store.map(Arc::new);
        let design = S::design(method, &vehicle, &settings, as_store(&store))
            .map_err(|source| ServiceError::Method { stage, source })?;
        let corners = (0..MAX_CORNERS)
            .map(|_| Slot::new(S::build(&design)))
            .collect();
        Ok(CornerAdapter {
            method,
            vehicle,
            live: LiveSettings::new(S::KIND, settings),
            design,
            corners,
            rebuilds: 0,
            store,
            rebuild: None,
        })
    }

    /// The method run.
    pub fn method(&self) -> S::Method {
        self.method
    }

    /// The vehicle the stages are built for.
    pub fn vehicle(&self) -> &VehicleConfig {
        &self.vehicle
    }

    /// The settings in effect.
    pub fn settings(&self) -> &MethodSettings {
        &self.live.settings
    }

    /// Look-ahead of the stages, samples.
    pub fn lag_samples(&self) -> usize {
        self.corners.first().map_or(0, |s| s.stage.lag_samples())
    }

    /// How many times a settings change rebuilt the corners (once per applied request).
    pub fn rebuilds(&self) -> u64 {
        self.rebuilds
    }
}

impl<S: CornerStage> Stage for CornerAdapter<S> {
    type In = S::In;
    type Out = S::Out;

    fn push(&mut self, corner: Corner, input: &S::In, out: &mut dyn FnMut(S::Out)) {
        let c = corner.index();
        if input.is_end_of_drive() {
            self.corners[c].flush(corner, S::source_t_ns(input), out);
            let mut marker = self.corners[c].stage.end_of_drive(corner, input);
            marker.set_seq(input.seq());
            out(marker);
            // The next drive starts from a fresh stage, as a new offline replay would.
            self.corners[c] = Slot::new(S::build(&self.design));
            return;
        }
        let slot = &mut self.corners[c];
        slot.pending.push_back(input.seq());
        if let Some(mut o) = slot.stage.push(corner, input)
            && let Some(seq) = slot.pending.pop_front()
        {
            o.set_seq(seq);
            out(o);
        }
    }

    fn is_invalid(&self, input: &S::In) -> bool {
        S::is_invalid(input)
    }

    fn settings(&mut self, req: &SettingsRequest, out: &mut dyn FnMut(S::Out)) -> SettingsAnswer {
        let change = match self.live.begin(req) {
            Begun::Answered(outcome) => return SettingsAnswer::Now(self.apply(outcome, out)),
            Begun::Build(change) => change,
        };
        // Designing takes milliseconds (longer for the paper's methods), far more than a
        // sample: it runs on a thread of its own while the corners go on with the design they
        // have.
        let (method, vehicle) = (self.method, self.vehicle.clone());
        let (settings, store) = (change.settings().clone(), self.store.clone());
        let worker = std::thread::Builder::new()
            .name(format!("{}-design", S::KIND.name()))
            .spawn(move || {
                S::design(method, &vehicle, &settings, as_store(&store)).map_err(|e| e.to_string())
            });
        match worker {
            Ok(worker) => {
                self.rebuild = Some(Rebuild { change, worker });
                SettingsAnswer::Later
            }
            Err(e) => {
                let outcome = self
                    .live
                    .complete(change, Err(format!("cannot start the design thread: {e}")));
                SettingsAnswer::Now(outcome.response)
            }
        }
    }

    fn poll_settings(&mut self, out: &mut dyn FnMut(S::Out)) -> Option<SettingsResponse> {
        if !self.rebuild.as_ref()?.worker.is_finished() {
            return None;
        }
        let Rebuild { change, worker } = self.rebuild.take()?;
        let built = worker
            .join()
            .unwrap_or_else(|_| Err("the design thread panicked".into()));
        let outcome = self.live.complete(change, built);
        Some(self.apply(outcome, out))
    }
}

impl<S: CornerStage> CornerAdapter<S> {
    /// Applies what a settings request came to: with a new design, every corner's held-back
    /// outputs are flushed and every corner started on it, all between the same two samples.
    fn apply(
        &mut self,
        outcome: Outcome<S::Design>,
        out: &mut dyn FnMut(S::Out),
    ) -> SettingsResponse {
        let Some(design) = outcome.built else {
            return outcome.response;
        };
        let now = crate::clock::monotonic_ns();
        for (slot, corner) in self.corners.iter_mut().zip(Corner::ALL) {
            slot.flush(corner, now, out);
            let mut stage = S::build(&design);
            stage.carry_over(&slot.stage);
            *slot = Slot::new(stage);
        }
        self.design = design;
        self.rebuilds += 1;
        outcome.response
    }
}

/// Options of a per-corner service binary.
#[derive(clap::Parser, Debug)]
#[command(version)]
pub struct StageArgs {
    /// Options every service accepts.
    #[command(flatten)]
    pub common: CommonArgs,
}

/// Loads the configuration of `args` and builds the adapter of `S` from it.
pub fn setup<S: CornerStage>(
    args: &StageArgs,
) -> Result<(BootConfig, CornerAdapter<S>), ServiceError> {
    let config = args.common.load()?;
    let vehicle = config.vehicle()?;
    let settings = config.method_settings()?;
    let method = S::method(&config)?;
    let adapter =
        CornerAdapter::with_design_cache(method, vehicle, settings, config.design_store())?;
    Ok((config, adapter))
}

/// The look-ahead a live decision may take, s (the Kalman smoother's and the classifier's
/// together); a stage set for more (`classifier.spatial.lookahead_s`, e.g. `--smooth`'s 30 s)
/// is warned about at start.
pub const LIVE_LOOK_AHEAD_S: f64 = 0.5;

/// Runs `adapter` on the service's topics until SIGINT/SIGTERM or until `stop` is set (checked
/// on every heartbeat tick; for running a service inside another process, e.g. a test).
pub fn run<S: CornerStage>(
    config: &BootConfig,
    adapter: &mut CornerAdapter<S>,
    stop: Option<&AtomicBool>,
) -> Result<Stopped, ServiceError> {
    let vid = &config.pipeline.vehicle_id;
    let ipc = Ipc::new(&config.iceoryx2, vid, S::KIND.name())?;
    for line in config.realtime.apply() {
        log::info(&line);
    }
    log::info(&format!(
        "{} {} for '{}' at {} Hz, look-ahead {} samples",
        adapter.method,
        S::KIND.name(),
        adapter.vehicle.name,
        adapter.vehicle.sample_rate_hz,
        adapter.lag_samples()
    ));
    let lag_s = adapter.lag_samples() as f64 / adapter.vehicle.sample_rate_hz;
    if lag_s > LIVE_LOOK_AHEAD_S + 1e-9 {
        log::warn(&format!(
            "look-ahead {lag_s:.2} s is over the {LIVE_LOOK_AHEAD_S} s a live decision may take: \
             its outputs suit a map or a replay, not a damper controller"
        ));
    }
    let (input, output) = S::topics(vid);
    let ports = StagePorts {
        kind: S::KIND,
        input: &input,
        output: &output,
        corners: config.pipeline.corners,
        flow: flow_of(config),
        stop,
        busy_poll: config.realtime.busy_poll,
    };
    Ok(run_stage(&ipc, &ports, adapter)?)
}

/// The whole `main` of a per-corner service binary: parse `argv` (program name first), set up,
/// run until SIGINT/SIGTERM; returns the exit status (see [`crate::service_main`]).
pub fn corner_service_main<S: CornerStage>(argv: impl IntoIterator<Item = String>) -> i32 {
    crate::service_main::<StageArgs, _>(
        S::PROGRAM,
        Some(S::ABOUT),
        argv,
        setup::<S>,
        |(config, mut adapter)| run(&config, &mut adapter, None).map(|_| Ended::Stopped),
    )
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use std::sync::{Condvar, Mutex};

    use roadprof_estimator::methods::ObserverMethod;
    use roadprof_proto::{CornerSample, RoadEstimate, settings_op, settings_status};

    use super::*;

    /// Closed while the test holds a design back.
    static GATE: (Mutex<bool>, Condvar) = (Mutex::new(true), Condvar::new());

    fn set_gate(open: bool) {
        *GATE.0.lock().unwrap() = open;
        GATE.1.notify_all();
    }

    /// A stage whose design is a gain (the observer's `settle_s`, any number will do) and whose
    /// output is the input's `z_s` times it: which design made an output is in the output.
    struct Gain(f64);

    impl CornerStage for Gain {
        type In = CornerSample;
        type Out = RoadEstimate;
        type Method = ObserverMethod;
        type Design = f64;
        const KIND: ServiceKind = ServiceKind::Observer;
        const PROGRAM: &'static str = "gain";
        const ABOUT: &'static str = "gain";

        fn topics(vehicle: &str) -> (String, String) {
            (vehicle.into(), vehicle.into())
        }
        fn method(_: &BootConfig) -> Result<ObserverMethod, ConfigError> {
            Ok(ObserverMethod::Kalman)
        }
        fn design(
            _: ObserverMethod,
            _: &VehicleConfig,
            settings: &MethodSettings,
            _: Option<&dyn SolutionStore>,
        ) -> Result<f64, EstimatorError> {
            let mut open = GATE.0.lock().unwrap();
            while !*open {
                open = GATE.1.wait(open).unwrap();
            }
            Ok(settings.observer.kalman.settle_s)
        }
        fn build(design: &f64) -> Self {
            Gain(*design)
        }
        fn lag_samples(&self) -> usize {
            0
        }
        fn is_invalid(_: &CornerSample) -> bool {
            false
        }
        fn push(&mut self, corner: Corner, input: &CornerSample) -> Option<RoadEstimate> {
            let mut e = RoadEstimate::end_of_drive(corner, input.t_s, input.t_ns);
            e.flags = 0;
            e.z_r_hat_m = input.z_s_m * self.0;
            Some(e)
        }
        fn finish(&mut self, _: Corner, _: u64, _: &mut dyn FnMut(RoadEstimate)) {}
        fn source_t_ns(input: &CornerSample) -> u64 {
            input.t_ns
        }
        fn end_of_drive(&self, corner: Corner, input: &CornerSample) -> RoadEstimate {
            RoadEstimate::end_of_drive(corner, input.t_s, input.t_ns)
        }
    }

    /// Polls `adapter` until the settings change it is designing is answered.
    fn finish_settings(adapter: &mut CornerAdapter<Gain>) -> SettingsResponse {
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
        loop {
            if let Some(resp) = adapter.poll_settings(&mut |_| {}) {
                return resp;
            }
            assert!(std::time::Instant::now() < deadline, "never answered");
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
    }

    fn sample(seq: u64) -> CornerSample {
        let mut s = CornerSample {
            seq,
            z_s_m: 1.0,
            ..CornerSample::default()
        };
        s.corner = Corner::FL as u8;
        s
    }

    fn outputs(adapter: &mut CornerAdapter<Gain>, seqs: std::ops::Range<u64>) -> Vec<(u64, f64)> {
        let mut got = Vec::new();
        for seq in seqs {
            adapter.push(Corner::FL, &sample(seq), &mut |o| {
                got.push((o.seq, o.z_r_hat_m))
            });
        }
        got
    }

    #[test]
    fn a_settings_change_is_designed_off_the_sample_path_and_swapped_in_between_two_samples() {
        let settings = MethodSettings::default();
        let old = settings.observer.kalman.settle_s;
        let new = old + 1.0;
        let vehicle = VehicleConfig::preset("sedan").unwrap();
        let mut adapter =
            CornerAdapter::<Gain>::new(ObserverMethod::Kalman, vehicle, settings).unwrap();
        assert_eq!(outputs(&mut adapter, 0..3), [(0, old), (1, old), (2, old)]);

        // The design is held back: the request is taken, not answered, and the samples go on
        // with the design they have.
        set_gate(false);
        let doc = format!(r#"{{"observer":{{"kalman":{{"settle_s":{new}}}}}}}"#);
        let req = SettingsRequest::with_doc(settings_op::APPLY, &doc).unwrap();
        let answer = Stage::settings(&mut adapter, &req, &mut |_| panic!("nothing to flush yet"));
        assert!(matches!(answer, SettingsAnswer::Later), "{answer:?}");
        assert_eq!(adapter.poll_settings(&mut |_| {}), None);
        assert_eq!(outputs(&mut adapter, 3..6), [(3, old), (4, old), (5, old)]);
        assert_eq!(adapter.settings().observer.kalman.settle_s, old);
        assert_eq!(adapter.rebuilds(), 0);

        // Once designed, the change is answered and every sample after it runs the new design.
        set_gate(true);
        let resp = finish_settings(&mut adapter);
        assert_eq!(resp.status, settings_status::OK, "{}", resp.message());
        assert_eq!(resp.changes, 1);
        assert_eq!(adapter.rebuilds(), 1);
        assert_eq!(adapter.settings().observer.kalman.settle_s, new);
        assert_eq!(outputs(&mut adapter, 6..8), [(6, new), (7, new)]);
        assert_eq!(adapter.poll_settings(&mut |_| {}), None);

        // A request that needs no design is answered at once.
        let get = Stage::settings(&mut adapter, &SettingsRequest::get(), &mut |_| {});
        assert!(matches!(get, SettingsAnswer::Now(r) if r.changes == 1));
    }
}
