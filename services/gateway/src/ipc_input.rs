//! The input thread: iceoryx2 subscriptions and settings clients, feeding the async side.
//!
//! iceoryx2 ports are not `Send`, so one OS thread owns the node and every port. It sleeps in a
//! WaitSet on the wake-up events of the states, estimates and heartbeat streams, plus a 5 ms
//! interval on which it answers settings commands from HTTP, publishes the gateway's own
//! heartbeat and checks for shutdown. Every message becomes an [`Input`] on the tokio channel;
//! when that channel is full the thread waits (the iceoryx2 buffer behind it holds one second),
//! so a lossless drive loses nothing and a live one drops in iceoryx2, where it is counted.
//!
//! Live settings go over iceoryx2 request-response, one whole change per request (see
//! `roadprof_service::live`). The thread keeps the effective settings in a cache, read with one
//! GET per service and refreshed when a service restarts or another client changed something
//! (the heartbeat's `started_ns` and `settings_changes` say so). A change is sent in two
//! phases: every service concerned first CHECKs its part (validates it completely and builds
//! its stages from it, applying nothing), and only when all accepted does each APPLY its part
//! (swapping in what it built, once). If an APPLY still fails (the service restarted between
//! the phases), the parts already applied are put back, so a refused change alters nothing.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result, anyhow};
use iceoryx2::prelude::*;
use roadprof_estimator::iso8608::{IsoClass, class_coordinate};
use roadprof_estimator::methods::{ClassifierMethod, MethodSettings, ObserverMethod};
use roadprof_proto::{
    Corner, Heartbeat, MAX_CORNERS, RoadEstimate, RoadState, SegmentRecord, ServiceKind,
    SettingsRequest, VehicleState, estimate_flags, heartbeat_state, names, settings_op,
    settings_status,
};
use roadprof_service::BootConfig;
use roadprof_service::ipc::{DataSubscriber, Ipc, SettingsClient};
use roadprof_service::{settings_tree, wire};
use serde_json::Value;
use tokio::sync::mpsc;

use crate::model::{
    CornerState, Counters, EffectiveSettings, EventMessage, ForwardError, Input, RoadPoint,
    SettingsCommand, Status,
};

/// Settings commands, heartbeat and stop are looked at this often.
const TICK: Duration = Duration::from_millis(5);
/// Time limit of one settings request (a CHECK builds the service's stages).
const SETTINGS_CALL: Duration = Duration::from_millis(1000);

/// How far `gd` lies inside `class`'s band: 1 at its geometric centre, 0 at a boundary or
/// beyond (class coordinate: one unit per class, boundaries at half-integers).
pub fn band_confidence(class: Option<IsoClass>, gd_n0_m3: f64) -> f64 {
    match class {
        Some(c) if gd_n0_m3.is_finite() && gd_n0_m3 > 0.0 => {
            let offset = (class_coordinate(gd_n0_m3) - c.index() as f64).abs();
            (1.0 - 2.0 * offset).clamp(0.0, 1.0)
        }
        _ => 0.0,
    }
}

/// The speed below which the running classifier gives no class (its `min_speed_mps`), m/s.
pub fn standing_speed(classifier: ClassifierMethod, s: &MethodSettings) -> f64 {
    match classifier {
        ClassifierMethod::Paper => s.classifier.paper.min_speed_mps,
        ClassifierMethod::Spatial | ClassifierMethod::Welch => s.classifier.spatial.min_speed_mps,
    }
}

/// The gateway's view of a classifier state; `None` for an end-of-drive marker or a bad corner.
/// A state without class below `standing_mps` is `standing`.
pub fn corner_state(rs: &RoadState, standing_mps: f64) -> Option<CornerState> {
    if rs.is_end_of_drive() {
        return None;
    }
    let corner = Corner::try_from(rs.corner).ok()?;
    let class = wire::state_class(rs);
    let unknown = |x: f64| if x > 0.0 { x } else { f64::NAN };
    let status = if class.is_some() {
        Status::Ok
    } else if rs.flags & (estimate_flags::V_MISSING | estimate_flags::SANITISED) != 0 {
        Status::Invalid
    } else if rs.v_mps < standing_mps {
        Status::Standing
    } else {
        Status::Settling
    };
    Some(CornerState {
        corner,
        seq: rs.seq,
        t_s: rs.t_s,
        distance_m: rs.distance_m,
        speed_mps: rs.v_mps,
        class,
        // The wire sends "unknown" as 0.
        gd_n0_m3: unknown(rs.gd_n0_m3),
        freq_hz: unknown(rs.freq_hz),
        amplitude_m: unknown(rs.amplitude_m),
        confidence: band_confidence(class, rs.gd_n0_m3),
        waviness: unknown(rs.waviness),
        event: rs.event_kind().map(|kind| EventMessage {
            kind,
            height_m: rs.event_depth_m,
            length_m: rs.event_length_m,
            distance_m: rs.event_distance_m,
        }),
        status,
        t_ns: rs.t_ns,
        source_t_ns: rs.source_t_ns,
        m_s_kg: unknown(rs.m_s_kg),
        m_us_kg: unknown(rs.m_us_kg),
        k_t_n_per_m: unknown(rs.k_t_n_per_m),
        // 0 is a reading here (nothing taken off); without a model there is none.
        body_accel_bias_mps2: if rs.m_s_kg > 0.0 {
            rs.body_accel_bias_mps2
        } else {
            f64::NAN
        },
        adaptation_resets: rs.adaptation_resets,
        wheel_refits: rs.wheel_refits,
        wheel_refit_resets: rs.wheel_refit_resets,
        moving_stops: rs.moving_stops,
    })
}

/// A service's counters from its heartbeat.
pub fn counters(hb: &Heartbeat) -> Counters {
    Counters {
        samples: hb.received.iter().sum(),
        invalid: hb.invalid.iter().sum(),
        dropped: hb.lost.iter().sum::<u64>() + hb.publish_errors,
    }
}

/// Settings clients of observer and classifier and the cache of what they run.
struct SettingsLink<'a> {
    observer: SettingsClient<'a>,
    classifier: SettingsClient<'a>,
    methods: (ObserverMethod, ClassifierMethod),
    template: MethodSettings,
    cache: Option<MethodSettings>,
    /// `(started_ns, settings_changes)` per service as last seen in a heartbeat, and as they
    /// were when the cache was filled (or after our own changes).
    seen: [(u64, u64); 2],
    cached: [(u64, u64); 2],
}

fn slot(kind: ServiceKind) -> usize {
    usize::from(kind == ServiceKind::Classifier)
}

impl SettingsLink<'_> {
    fn call(
        &mut self,
        kind: ServiceKind,
        req: SettingsRequest,
    ) -> Result<roadprof_proto::SettingsResponse, ForwardError> {
        let client = if kind == ServiceKind::Classifier {
            &mut self.classifier
        } else {
            &mut self.observer
        };
        client
            .call(req, SETTINGS_CALL)
            .map_err(|e| ForwardError::Unavailable {
                service: kind.name(),
                reason: e.to_string(),
            })
    }

    fn on_heartbeat(&mut self, hb: &Heartbeat) {
        if let Some(kind @ (ServiceKind::Observer | ServiceKind::Classifier)) =
            ServiceKind::from_wire(hb.service)
        {
            self.seen[slot(kind)] = (hb.started_ns, hb.settings_changes);
        }
    }

    /// The running classifier's standing-still speed, as far as the gateway knows.
    fn standing_mps(&self) -> f64 {
        standing_speed(
            self.methods.1,
            self.cache.as_ref().unwrap_or(&self.template),
        )
    }

    fn effective(&self, settings: MethodSettings) -> EffectiveSettings {
        EffectiveSettings {
            observer_method: self.methods.0,
            classifier_method: self.methods.1,
            settings,
        }
    }

    /// The effective settings, read again when a service restarted or was changed by another
    /// client since the cache was filled.
    fn get(&mut self) -> Result<EffectiveSettings, ForwardError> {
        if let Some(c) = &self.cache
            && self.seen == self.cached
        {
            return Ok(self.effective(c.clone()));
        }
        let seen_before = self.seen;
        let mut tree = settings_tree::to_tree(&self.template);
        for kind in SETTINGS_SERVICES {
            let r = self.call(kind, SettingsRequest::get())?;
            let doc: Value = serde_json::from_str(r.doc()).map_err(|e| undecodable(kind, e))?;
            settings_tree::merge(&mut tree, doc);
        }
        let settings =
            settings_tree::from_tree(tree).map_err(|e| undecodable(ServiceKind::Observer, e))?;
        self.cache = Some(settings.clone());
        self.cached = seen_before;
        Ok(self.effective(settings))
    }

    /// One request to `kind` with `doc`; a refusal names the service and the field.
    fn send_part(
        &mut self,
        kind: ServiceKind,
        op: u8,
        doc: &Value,
    ) -> Result<roadprof_proto::SettingsResponse, ForwardError> {
        let req =
            SettingsRequest::with_doc(op, &doc.to_string()).map_err(|e| ForwardError::Refused {
                service: kind.name(),
                field: String::new(),
                reason: e.to_string(),
            })?;
        let r = self.call(kind, req)?;
        if r.status != settings_status::OK {
            return Err(ForwardError::Refused {
                service: kind.name(),
                field: r.field().to_string(),
                reason: r.message().to_string(),
            });
        }
        if op == settings_op::APPLY {
            self.cached[slot(kind)].1 = r.changes;
            self.seen[slot(kind)].1 = self.seen[slot(kind)].1.max(r.changes);
        }
        Ok(r)
    }

    /// Changes the services' settings to `new` (validated by the caller): each service
    /// concerned gets its part of the difference in one request, checked everywhere before it
    /// is applied anywhere.
    fn apply(&mut self, new: &MethodSettings) -> Result<EffectiveSettings, ForwardError> {
        let current = self.get()?.settings;
        let change = settings_tree::diff(&current, new);
        let undo = settings_tree::diff(new, &current);
        let parts: Vec<(ServiceKind, Value, Value)> = SETTINGS_SERVICES
            .into_iter()
            .filter_map(|kind| {
                let part = change.get(kind.name())?;
                let mut one = serde_json::Map::new();
                one.insert(kind.name().to_string(), part.clone());
                let mut back = serde_json::Map::new();
                back.insert(
                    kind.name().to_string(),
                    undo.get(kind.name()).cloned().unwrap_or(Value::Null),
                );
                Some((kind, Value::Object(one), Value::Object(back)))
            })
            .collect();
        for (kind, part, _) in &parts {
            self.send_part(*kind, settings_op::CHECK, part)?;
        }
        let mut tree = settings_tree::to_tree(&current);
        for (i, (kind, part, _)) in parts.iter().enumerate() {
            match self.send_part(*kind, settings_op::APPLY, part) {
                Ok(r) => {
                    let doc: Value =
                        serde_json::from_str(r.doc()).map_err(|e| undecodable(*kind, e))?;
                    settings_tree::merge(&mut tree, doc);
                }
                Err(e) => {
                    for (kind, _, back) in parts[..i].iter().rev() {
                        let _ = self.send_part(*kind, settings_op::APPLY, back);
                    }
                    // What the services run now is read again on the next request.
                    self.cache = None;
                    return Err(e);
                }
            }
        }
        let settings =
            settings_tree::from_tree(tree).map_err(|e| undecodable(ServiceKind::Observer, e))?;
        self.cache = Some(settings.clone());
        Ok(self.effective(settings))
    }
}

/// The services with live settings.
const SETTINGS_SERVICES: [ServiceKind; 2] = [ServiceKind::Observer, ServiceKind::Classifier];

fn undecodable(kind: ServiceKind, e: impl std::fmt::Display) -> ForwardError {
    ForwardError::Unavailable {
        service: kind.name(),
        reason: format!("effective settings do not decode: {e}"),
    }
}

/// A running input thread.
#[derive(Debug)]
pub struct InputThread {
    stop: Arc<AtomicBool>,
    join: std::thread::JoinHandle<Result<()>>,
}

impl InputThread {
    /// Asks the thread to stop and waits for it (it drops its ports and node, removing their
    /// shared memory).
    pub fn stop(self) -> Result<()> {
        self.stop.store(true, Ordering::Relaxed);
        self.join
            .join()
            .map_err(|_| anyhow!("the input thread panicked"))?
    }
}

/// Starts the input thread for the pipeline of `boot`. `road` subscribes to road estimates
/// for publication; the road segments and the vehicle state come from the vehicle service;
/// `on_exit` runs when the thread ends by itself (a termination signal that iceoryx2 caught,
/// or an error), so the caller can stop the rest.
pub fn spawn(
    boot: BootConfig,
    road: bool,
    inputs: mpsc::Sender<Input>,
    settings: mpsc::Receiver<SettingsCommand>,
    on_exit: impl FnOnce() + Send + 'static,
) -> Result<InputThread> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let join = std::thread::Builder::new()
        .name("roadprof-iox".into())
        .spawn(move || {
            let result = run(&boot, road, &inputs, settings, &flag, &ready_tx);
            if let Err(e) = &result {
                let _ = ready_tx.send(Err(anyhow!("{e:#}")));
            }
            on_exit();
            result
        })
        .context("starting the input thread")?;
    // Report a failure to open iceoryx2 at start, not later.
    match ready_rx.recv_timeout(Duration::from_secs(30)) {
        Ok(Ok(())) => Ok(InputThread { stop, join }),
        Ok(Err(e)) => Err(e),
        Err(_) => Err(anyhow!("the input thread did not start")),
    }
}

/// The vehicle service's road segments, for Zenoh (end-of-drive markers are not segments).
fn drain_segments(
    segments: &DataSubscriber<SegmentRecord>,
    deliver: &impl Fn(Input, &mut bool),
    closed: &mut bool,
) {
    let _ = segments.drain(|r| {
        if r.is_end_of_drive() {
            return;
        }
        if let Ok(corner) = Corner::try_from(r.corner) {
            let (segment, place) = wire::road_segment(r);
            deliver(
                Input::Segment {
                    corner,
                    segment,
                    place,
                },
                closed,
            );
        }
    });
}

/// The vehicle service's fused states (end-of-drive markers are not states).
fn drain_vehicle(
    vehicle: &DataSubscriber<VehicleState>,
    deliver: &impl Fn(Input, &mut bool),
    closed: &mut bool,
) {
    let _ = vehicle.drain(|v| {
        if !v.is_end_of_drive() {
            deliver(Input::Vehicle(*v), closed);
        }
    });
}

fn drain_states(
    states: &DataSubscriber<RoadState>,
    standing_mps: f64,
    beat: &mut Heartbeat,
    deliver: &impl Fn(Input, &mut bool),
    closed: &mut bool,
) {
    let _ = states.drain(|rs| {
        let c = usize::from(rs.corner).min(MAX_CORNERS - 1);
        beat.received[c] += 1;
        if rs.is_end_of_drive() {
            if let Ok(corner) = Corner::try_from(rs.corner) {
                deliver(Input::EndOfDrive { corner }, closed);
            }
        } else if let Some(s) = corner_state(rs, standing_mps) {
            deliver(Input::State(s), closed);
        }
    });
}

fn run(
    boot: &BootConfig,
    road: bool,
    inputs: &mpsc::Sender<Input>,
    mut settings_rx: mpsc::Receiver<SettingsCommand>,
    stop: &AtomicBool,
    ready: &std::sync::mpsc::Sender<Result<()>>,
) -> Result<()> {
    let vehicle = &boot.pipeline.vehicle_id;
    let ipc = Ipc::new(&boot.iceoryx2, vehicle, "gateway")?;
    let mut heartbeat = ipc.heartbeat_publisher(ServiceKind::Gateway, boot.pipeline.corners)?;
    let states = ipc.subscriber::<RoadState>(&names::states(vehicle))?;
    let estimates = ipc.subscriber::<RoadEstimate>(&names::estimates(vehicle))?;
    let segments = ipc.subscriber::<SegmentRecord>(&names::segments(vehicle))?;
    let car = ipc.subscriber::<VehicleState>(&names::vehicle(vehicle))?;
    let beats = ipc.heartbeat_subscriber()?;
    let mut link = SettingsLink {
        observer: ipc.settings_client(ServiceKind::Observer)?,
        classifier: ipc.settings_client(ServiceKind::Classifier)?,
        methods: (boot.observer_method()?, boot.classifier_method()?),
        template: boot.method_settings()?,
        cache: None,
        seen: [(0, 0); 2],
        cached: [(0, 0); 2],
    };
    let waitset = ipc.waitset()?;
    let g_states = waitset
        .attach_notification(states.listener())
        .map_err(|e| anyhow!("attach states: {e:?}"))?;
    let g_estimates = waitset
        .attach_notification(estimates.listener())
        .map_err(|e| anyhow!("attach estimates: {e:?}"))?;
    let g_segments = waitset
        .attach_notification(segments.listener())
        .map_err(|e| anyhow!("attach segments: {e:?}"))?;
    let g_car = waitset
        .attach_notification(car.listener())
        .map_err(|e| anyhow!("attach vehicle: {e:?}"))?;
    let g_beats = waitset
        .attach_notification(beats.listener())
        .map_err(|e| anyhow!("attach heartbeats: {e:?}"))?;
    let tick = waitset
        .attach_interval(TICK)
        .map_err(|e| anyhow!("attach interval: {e:?}"))?;
    heartbeat.publish()?;
    let _ = ready.send(Ok(()));
    tracing::info!(vehicle = %vehicle, "iceoryx2 input ready");

    let mut valid = [false; MAX_CORNERS];
    let mut closed = false;
    let deliver = |input: Input, closed: &mut bool| {
        // Wait when the hub lags (the iceoryx2 buffer behind holds a second); stop feeding
        // once the async side is gone.
        if !*closed && inputs.blocking_send(input).is_err() {
            *closed = true;
        }
    };
    let result = waitset.wait_and_process(|id| {
        let ticked = id.has_event_from(&tick);
        if id.has_event_from(&g_states) || ticked {
            let standing = link.standing_mps();
            drain_states(
                &states,
                standing,
                &mut heartbeat.beat,
                &deliver,
                &mut closed,
            );
        }
        if id.has_event_from(&g_segments) || ticked {
            drain_segments(&segments, &deliver, &mut closed);
        }
        if id.has_event_from(&g_car) || ticked {
            drain_vehicle(&car, &deliver, &mut closed);
        }
        if id.has_event_from(&g_estimates) || ticked {
            let _ = estimates.drain(|e| {
                let Ok(corner) = Corner::try_from(e.corner) else {
                    return;
                };
                if e.is_end_of_drive() {
                    valid[corner.index()] = false;
                    return;
                }
                let is_valid = e.flags & estimate_flags::VALID != 0;
                if valid[corner.index()] && !is_valid {
                    deliver(Input::ObserverReset { corner }, &mut closed);
                }
                valid[corner.index()] = is_valid;
                if road {
                    deliver(
                        Input::Road(RoadPoint {
                            corner,
                            seq: e.seq,
                            t_s: e.t_s,
                            z_r_m: e.z_r_hat_m,
                            valid: is_valid,
                        }),
                        &mut closed,
                    );
                }
            });
        }
        if id.has_event_from(&g_beats) || ticked {
            let _ = beats.drain(|hb| {
                link.on_heartbeat(hb);
                match ServiceKind::from_wire(hb.service) {
                    Some(ServiceKind::Gateway) | None => {}
                    Some(service) => {
                        deliver(
                            Input::Heartbeat {
                                service,
                                counters: counters(hb),
                            },
                            &mut closed,
                        );
                        if hb.state == heartbeat_state::STOPPING {
                            tracing::info!("{} is stopping", service.name());
                        }
                    }
                }
            });
        }
        if ticked {
            while let Ok(cmd) = settings_rx.try_recv() {
                match cmd {
                    SettingsCommand::Get { reply } => {
                        let _ = reply.send(link.get());
                    }
                    SettingsCommand::Apply { settings, reply } => {
                        let _ = reply.send(link.apply(&settings));
                    }
                }
            }
            let _ = heartbeat.maybe_publish();
            if stop.load(Ordering::Relaxed) {
                return CallbackProgression::Stop;
            }
        }
        CallbackProgression::Continue
    });
    // What arrived while stopping still goes out.
    drain_states(
        &states,
        link.standing_mps(),
        &mut heartbeat.beat,
        &deliver,
        &mut closed,
    );
    drain_segments(&segments, &deliver, &mut closed);
    drain_vehicle(&car, &deliver, &mut closed);
    heartbeat.beat.state = heartbeat_state::STOPPING;
    let _ = heartbeat.publish();
    result.map_err(|e| anyhow!("iceoryx2 wait: {e:?}"))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn confidence_is_the_band_margin() {
        let c = IsoClass::C;
        assert!((band_confidence(Some(c), c.gd_geometric_mean_m3()) - 1.0).abs() < 1e-12);
        // Halfway between the centre and the upper boundary: 0.5.
        let q = c.gd_geometric_mean_m3() * 2f64.sqrt();
        assert!((band_confidence(Some(c), q) - 0.5).abs() < 1e-9);
        assert_eq!(band_confidence(Some(c), c.gd_upper_m3()), 0.0);
        assert_eq!(band_confidence(Some(c), 1.0), 0.0);
        assert_eq!(band_confidence(None, 1e-4), 0.0);
        assert_eq!(band_confidence(Some(c), 0.0), 0.0);
    }

    #[test]
    fn states_map_status_and_unknowns() {
        let mut rs = RoadState {
            corner: 2,
            class: 3,
            v_mps: 10.0,
            gd_n0_m3: 1e-3,
            freq_hz: 2.0,
            amplitude_m: 0.01,
            flags: estimate_flags::VALID,
            ..RoadState::default()
        };
        let s = corner_state(&rs, 1.0).unwrap();
        assert_eq!(
            (s.corner, s.class, s.status),
            (Corner::RL, Some(IsoClass::D), Status::Ok)
        );
        rs.class = roadprof_proto::CLASS_NONE;
        rs.gd_n0_m3 = 0.0;
        let s = corner_state(&rs, 1.0).unwrap();
        assert_eq!(s.status, Status::Settling);
        // Below the classifier's (changed) standing-still speed.
        assert_eq!(corner_state(&rs, 90.0).unwrap().status, Status::Standing);
        assert!(s.gd_n0_m3.is_nan());
        rs.v_mps = 0.2;
        assert_eq!(corner_state(&rs, 1.0).unwrap().status, Status::Standing);
        rs.flags |= estimate_flags::V_MISSING;
        assert_eq!(corner_state(&rs, 1.0).unwrap().status, Status::Invalid);
        rs.flags = estimate_flags::END_OF_DRIVE;
        assert!(corner_state(&rs, 1.0).is_none());
        rs.flags = 0;
        rs.corner = 9;
        assert!(corner_state(&rs, 1.0).is_none());
    }
}
