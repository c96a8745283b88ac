//! The gateway's core: the latest state of every corner and service, and the decision of what to
//! publish when.
//!
//! One task ([`run_hub`]) consumes the [`Input`] channel, updates [`Shared`] (read by HTTP and
//! the Zenoh queryable) and the metrics, and hands publications to the Zenoh side and the live
//! page's event stream. A corner's state is published at once when its class changes (so a
//! subscriber sees every change) and otherwise at most at `state_hz`, the latest one; road
//! estimates are decimated on drive time so the same drive gives the same publications. The
//! decision logic ([`Scheduler`]) is plain data, tested without tasks or clocks.

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use roadprof_estimator::iso8608::IsoClass;
use tokio::sync::{broadcast, mpsc, watch};
use tokio::time::{Instant, MissedTickBehavior};

use crate::config::GatewayConfig;
use crate::metrics::Metrics;
use crate::model::{Corner, CornerState, Counters, Input, RoadPoint, ServiceKind, SettingsCommand};
use roadprof_proto::VehicleState;
use roadprof_proto::zenoh::{
    StateMessage, VehicleMessage, WIRE_VERSION, encode_state, encode_vehicle,
};
use roadprof_service::clock::monotonic_ns;
use roadprof_service::wire;

pub use roadprof_proto::zenoh::unix_now_ns;

/// A host-monotonic stamp as Unix-epoch ns (0 stays 0): what remote hosts can compare.
pub fn monotonic_to_unix_ns(t_ns: u64) -> u64 {
    if t_ns == 0 {
        return 0;
    }
    let (unix, mono) = (unix_now_ns(), monotonic_ns());
    unix.saturating_sub(mono.saturating_sub(t_ns))
}

fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

fn finite_or_zero(x: f64) -> f64 {
    if x.is_finite() { x } else { 0.0 }
}

/// The Zenoh/HTTP JSON of a corner's state.
pub fn state_message(vehicle: &str, s: &CornerState) -> StateMessage {
    StateMessage {
        v: WIRE_VERSION,
        vehicle: vehicle.to_string(),
        corner: s.corner,
        seq: s.seq,
        t_s: finite_or_zero(s.t_s),
        distance_m: finite_or_zero(s.distance_m),
        speed_mps: finite_or_zero(s.speed_mps),
        class: s.class.map(wire::wire_class),
        gd_n0_m3: finite(s.gd_n0_m3),
        freq_hz: finite(s.freq_hz),
        amplitude_m: finite(s.amplitude_m),
        confidence: finite_or_zero(s.confidence).clamp(0.0, 1.0),
        status: s.status,
        stamp_ns: monotonic_to_unix_ns(s.t_ns),
        waviness: finite(s.waviness).filter(|w| *w > 0.0),
        event: s.event,
        m_s_kg: finite(s.m_s_kg),
        m_us_kg: finite(s.m_us_kg),
        k_t_n_per_m: finite(s.k_t_n_per_m),
        body_accel_bias_mps2: finite(s.body_accel_bias_mps2),
    }
}

/// A service's liveness as the gateway knows it.
#[derive(Debug, Clone, Copy)]
pub struct ServiceSeen {
    /// When its last heartbeat arrived.
    pub at: Instant,
    /// Its counters then.
    pub counters: Counters,
}

/// Points of the live page's Gd track kept per corner (a minute at 10 Hz).
pub const TRACK_POINTS: usize = 600;

/// What the hub knows, behind a mutex held only for copies.
#[derive(Debug, Default)]
pub struct Latest {
    /// Recently published `(t_s, gd_n0_m3)` per corner, for the live page's track.
    pub track: [std::collections::VecDeque<(f64, f64)>; 4],
    /// Latest state per corner.
    pub states: [Option<CornerState>; 4],
    /// Latest heartbeat per service, indexed by its wire value.
    pub services: [Option<ServiceSeen>; ServiceKind::ALL.len()],
    /// The vehicle service's latest fused state.
    pub vehicle: Option<VehicleState>,
}

/// State shared by the hub, the HTTP handlers and the Zenoh queryable.
#[derive(Debug)]
pub struct Shared {
    vehicle: String,
    /// Boot configuration.
    pub config: GatewayConfig,
    /// Settings token (config or `ROADPROF_TOKEN`); `None` disables settings changes.
    pub token: Option<String>,
    /// Metrics (the hub updates counters; rendering takes the lock briefly).
    pub metrics: Mutex<Metrics>,
    latest: Mutex<Latest>,
    /// Published states and fused vehicle states as JSON, for the live page's event stream.
    pub events: broadcast::Sender<PageEvent>,
    /// Requests to the settings side.
    pub settings: mpsc::Sender<SettingsCommand>,
    /// Serialises settings changes (read-modify-write of the effective settings).
    pub settings_lock: tokio::sync::Mutex<()>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic while holding these locks cannot leave them inconsistent (plain value copies), so
    // a poisoned lock is still usable.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Shared {
    /// New shared state.
    pub fn new(
        vehicle: &str,
        config: GatewayConfig,
        settings: mpsc::Sender<SettingsCommand>,
    ) -> Arc<Shared> {
        let token = config.token();
        let metrics = Metrics::new();
        metrics.touch_corners(&Corner::ALL);
        let (events, _) = broadcast::channel(256);
        Arc::new(Shared {
            vehicle: vehicle.to_string(),
            config,
            token,
            metrics: Mutex::new(metrics),
            latest: Mutex::new(Latest::default()),
            events,
            settings,
            settings_lock: tokio::sync::Mutex::new(()),
        })
    }

    /// The vehicle id.
    pub fn vehicle(&self) -> &str {
        &self.vehicle
    }

    /// Every corner's latest state, in corner order.
    pub fn states(&self) -> Vec<CornerState> {
        lock(&self.latest)
            .states
            .iter()
            .flatten()
            .copied()
            .collect()
    }

    /// Every expected service: its heartbeat age (`None` before the first) and whether it is fresh.
    pub fn service_ages(&self) -> Vec<(ServiceKind, Option<Duration>, bool)> {
        let now = Instant::now();
        let stale = Duration::from_secs_f64(self.config.health.stale_after_s);
        let latest = lock(&self.latest);
        self.config
            .health_services()
            .into_iter()
            .map(|k| {
                let age = latest.services[k as usize].map(|s| now.duration_since(s.at));
                (k, age, age.is_some_and(|a| a <= stale))
            })
            .collect()
    }

    /// The recent Gd track of every corner (published states with a finite Gd).
    pub fn track(&self) -> [Vec<(f64, f64)>; 4] {
        let latest = lock(&self.latest);
        std::array::from_fn(|i| latest.track[i].iter().copied().collect())
    }

    fn record_published(&self, s: &CornerState) {
        if s.gd_n0_m3.is_finite() && s.gd_n0_m3 > 0.0 {
            let mut latest = lock(&self.latest);
            let t = &mut latest.track[s.corner.index()];
            if t.len() == TRACK_POINTS {
                t.pop_front();
            }
            t.push_back((s.t_s, s.gd_n0_m3));
        }
    }

    /// The metrics text, with the liveness gauges brought up to date.
    pub fn render_metrics(&self) -> String {
        let ages = self.service_ages();
        let metrics = lock(&self.metrics);
        for (k, age, fresh) in ages {
            metrics.set_service(k, fresh, age.map(|a| a.as_secs_f64()));
        }
        metrics.render()
    }

    /// Records a corner's new state (latest value and metrics).
    pub fn record_state(&self, s: &CornerState) {
        lock(&self.latest).states[s.corner.index()] = Some(*s);
        let latency =
            (s.source_t_ns > 0).then(|| (monotonic_ns() as f64 - s.source_t_ns as f64) * 1e-9);
        lock(&self.metrics).on_state(s, latency);
    }

    /// The vehicle service's latest fused state.
    pub fn vehicle_state(&self) -> Option<VehicleState> {
        lock(&self.latest).vehicle
    }

    /// The latest fused state as the Zenoh JSON (`None` before the first).
    pub fn vehicle_message(&self) -> Option<VehicleMessage> {
        self.vehicle_state()
            .map(|v| VehicleMessage::of_state(self.vehicle(), &v, monotonic_to_unix_ns(v.t_ns)))
    }

    /// Records the vehicle service's fused state (latest value and metrics).
    pub fn record_vehicle(&self, v: &VehicleState) {
        lock(&self.latest).vehicle = Some(*v);
        lock(&self.metrics).on_vehicle(v);
    }

    /// Records a service's heartbeat.
    pub fn record_heartbeat(&self, service: ServiceKind, counters: Counters) {
        lock(&self.latest).services[service as usize] = Some(ServiceSeen {
            at: Instant::now(),
            counters,
        });
        lock(&self.metrics).on_counters(service, counters);
    }

    /// The JSON a published state goes out as.
    pub fn state_json(&self, s: &CornerState) -> String {
        encode_state(&state_message(self.vehicle(), s))
    }
}

/// One server-sent event of the live page: its event name and JSON data.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PageEvent {
    /// `state` (a corner's [`StateMessage`]) or `vehicle` (the car's [`VehicleMessage`]).
    pub kind: &'static str,
    /// The message as published over Zenoh.
    pub json: Arc<str>,
}

/// A publication for the Zenoh side.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Outgoing {
    /// A corner's state.
    State(CornerState),
    /// A decimated road estimate.
    Road(RoadPoint),
    /// A segment of road a corner drove, and where it lies.
    Segment(
        Corner,
        roadprof_estimator::classify::RoadSegment,
        roadprof_service::wire::SegmentPlace,
    ),
    /// The fused vehicle state.
    Vehicle(VehicleState),
}

/// Which fused vehicle states to publish: every class change at once, else one per state
/// period of drive time.
#[derive(Debug, Clone, Copy)]
pub struct VehicleSchedule {
    period_s: f64,
    last: Option<(u8, f64)>,
}

impl VehicleSchedule {
    /// One state per `1 / state_hz` s of drive time besides class changes (0 = changes only).
    pub fn new(state_hz: f64) -> VehicleSchedule {
        VehicleSchedule {
            period_s: if state_hz > 0.0 {
                1.0 / state_hz
            } else {
                f64::INFINITY
            },
            last: None,
        }
    }

    /// True when `v` is to be published.
    pub fn on_state(&mut self, v: &VehicleState) -> bool {
        let due = match self.last {
            None => true,
            Some((class, t)) => class != v.class || v.t_s - t >= self.period_s || v.t_s < t,
        };
        if due {
            self.last = Some((v.class, v.t_s));
        }
        due
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct CornerSchedule {
    /// Class of the last state received (`Some(None)`: a state without class was received).
    last_class: Option<Option<IsoClass>>,
    /// The latest state not yet published.
    pending: Option<CornerState>,
    /// Drive time of the last published road estimate.
    last_road_t_s: Option<f64>,
}

/// Decides which states and road estimates to publish.
#[derive(Debug, Clone)]
pub struct Scheduler {
    corners: [CornerSchedule; 4],
    /// Drive-time spacing of road estimates, s; `None` = road publication off.
    road_period_s: Option<f64>,
}

impl Scheduler {
    /// A scheduler publishing road estimates at `road_hz` of drive time (0 = none).
    pub fn new(road_hz: f64) -> Scheduler {
        Scheduler {
            corners: [CornerSchedule::default(); 4],
            road_period_s: (road_hz > 0.0).then(|| 1.0 / road_hz),
        }
    }

    /// A new state: `Some` to publish now (the first one and every class change), else kept as
    /// the corner's pending state for the next tick.
    pub fn on_state(&mut self, s: CornerState) -> Option<CornerState> {
        let c = &mut self.corners[s.corner.index()];
        let changed = c.last_class != Some(s.class);
        c.last_class = Some(s.class);
        if changed {
            c.pending = None;
            Some(s)
        } else {
            c.pending = Some(s);
            None
        }
    }

    /// The periodic tick: every corner's pending state.
    pub fn on_tick(&mut self) -> Vec<CornerState> {
        self.corners
            .iter_mut()
            .filter_map(|c| c.pending.take())
            .collect()
    }

    /// The corner's pending state, now (end of a drive).
    pub fn flush(&mut self, corner: Corner) -> Option<CornerState> {
        self.corners[corner.index()].pending.take()
    }

    /// A new road estimate: `Some` when it is due.
    pub fn on_road(&mut self, p: RoadPoint) -> Option<RoadPoint> {
        let period = self.road_period_s?;
        let c = &mut self.corners[p.corner.index()];
        // A time going backwards is a new drive (or a restarted source): start again.
        let due = match c.last_road_t_s {
            None => true,
            Some(t) => p.t_s >= t + period * (1.0 - 1e-9) || p.t_s < t,
        };
        if due {
            c.last_road_t_s = Some(p.t_s);
            Some(p)
        } else {
            None
        }
    }
}

/// Consumes the inputs until `shutdown` turns true (or both the inputs close and shutdown
/// comes); on shutdown, flushes pending states to `out` before returning.
pub async fn run_hub(
    shared: Arc<Shared>,
    mut inputs: mpsc::Receiver<Input>,
    out: mpsc::Sender<Outgoing>,
    mut shutdown: watch::Receiver<bool>,
) {
    let cfg = &shared.config.zenoh;
    let mut scheduler = Scheduler::new(cfg.road_hz);
    let mut car = VehicleSchedule::new(cfg.state_hz);
    // state_hz = 0: only class changes (and the flush) are published.
    let period = if cfg.state_hz > 0.0 {
        Duration::from_secs_f64(1.0 / cfg.state_hz)
    } else {
        Duration::from_secs(3600)
    };
    let mut tick = tokio::time::interval_at(Instant::now() + period, period);
    tick.set_missed_tick_behavior(MissedTickBehavior::Skip);
    let mut inputs_open = true;
    let send = |o: Outgoing| {
        // No live page listening is the normal case: ignore "no receivers".
        match &o {
            Outgoing::State(s) => {
                shared.record_published(s);
                let _ = shared.events.send(PageEvent {
                    kind: "state",
                    json: Arc::from(shared.state_json(s)),
                });
            }
            Outgoing::Vehicle(v) => {
                let m = VehicleMessage::of_state(shared.vehicle(), v, monotonic_to_unix_ns(v.t_ns));
                let _ = shared.events.send(PageEvent {
                    kind: "vehicle",
                    json: Arc::from(encode_vehicle(&m)),
                });
            }
            _ => {}
        }
        if out.try_send(o).is_err() {
            lock(&shared.metrics).on_publish_drop();
        }
    };
    loop {
        tokio::select! {
            biased;
            changed = shutdown.changed() => {
                if changed.is_err() || *shutdown.borrow() {
                    break;
                }
            }
            input = inputs.recv(), if inputs_open => match input {
                None => inputs_open = false,
                Some(Input::State(s)) => {
                    shared.record_state(&s);
                    if let Some(s) = scheduler.on_state(s) {
                        send(Outgoing::State(s));
                    }
                }
                Some(Input::Road(p)) => {
                    if let Some(p) = scheduler.on_road(p) {
                        send(Outgoing::Road(p));
                    }
                }
                Some(Input::Heartbeat { service, counters }) => {
                    shared.record_heartbeat(service, counters);
                }
                Some(Input::EndOfDrive { corner }) => {
                    if let Some(s) = scheduler.flush(corner) {
                        send(Outgoing::State(s));
                    }
                }
                Some(Input::ObserverReset { corner }) => {
                    lock(&shared.metrics).on_observer_reset(corner);
                }
                Some(Input::Segment { corner, segment, place }) => {
                    send(Outgoing::Segment(corner, segment, place));
                }
                Some(Input::Vehicle(v)) => {
                    shared.record_vehicle(&v);
                    if car.on_state(&v) {
                        send(Outgoing::Vehicle(v));
                    }
                }
            },
            _ = tick.tick() => {
                for s in scheduler.on_tick() {
                    send(Outgoing::State(s));
                }
            }
        }
    }
    // Whatever arrived but was not yet published goes out before the gateway stops, so a
    // subscriber sees the last state of a drive.
    while let Ok(input) = inputs.try_recv() {
        match input {
            Input::State(s) => {
                shared.record_state(&s);
                if let Some(s) = scheduler.on_state(s) {
                    send(Outgoing::State(s));
                }
            }
            Input::Segment {
                corner,
                segment,
                place,
            } => send(Outgoing::Segment(corner, segment, place)),
            Input::Vehicle(v) => {
                shared.record_vehicle(&v);
                if car.on_state(&v) {
                    send(Outgoing::Vehicle(v));
                }
            }
            _ => {}
        }
    }
    for s in scheduler.on_tick() {
        send(Outgoing::State(s));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Status;

    fn state(corner: Corner, seq: u64, class: Option<IsoClass>) -> CornerState {
        CornerState {
            corner,
            seq,
            t_s: seq as f64 * 0.005,
            distance_m: 0.0,
            speed_mps: 10.0,
            class,
            gd_n0_m3: 1e-4,
            freq_hz: 1.0,
            amplitude_m: 0.01,
            confidence: 1.0,
            waviness: 2.0,
            event: None,
            status: Status::Ok,
            t_ns: 0,
            source_t_ns: 0,
            m_s_kg: 400.0,
            m_us_kg: 40.0,
            k_t_n_per_m: 200_000.0,
            body_accel_bias_mps2: 0.0,
            adaptation_resets: 0,
            wheel_refits: 0,
            wheel_refit_resets: 0,
            moving_stops: 0,
        }
    }

    fn road(corner: Corner, t_s: f64) -> RoadPoint {
        RoadPoint {
            corner,
            seq: 0,
            t_s,
            z_r_m: 0.0,
            valid: true,
        }
    }

    #[test]
    fn class_changes_publish_at_once_the_rest_on_ticks() {
        let mut s = Scheduler::new(0.0);
        let c = Some(IsoClass::C);
        let d = Some(IsoClass::D);
        // First state of a corner (even without class) is published at once.
        assert_eq!(
            s.on_state(state(Corner::FL, 1, None)).map(|x| x.seq),
            Some(1)
        );
        assert_eq!(s.on_state(state(Corner::FL, 2, c)).map(|x| x.seq), Some(2));
        assert!(s.on_state(state(Corner::FL, 3, c)).is_none());
        assert!(s.on_state(state(Corner::FL, 4, c)).is_none());
        assert_eq!(s.on_state(state(Corner::FR, 1, d)).map(|x| x.seq), Some(1));
        // The tick publishes the latest pending state of each corner, once.
        let t: Vec<_> = s.on_tick().iter().map(|x| (x.corner, x.seq)).collect();
        assert_eq!(t, [(Corner::FL, 4)]);
        assert!(s.on_tick().is_empty());
        // A change supersedes the pending state.
        assert!(s.on_state(state(Corner::FL, 5, c)).is_none());
        assert_eq!(s.on_state(state(Corner::FL, 6, d)).map(|x| x.seq), Some(6));
        assert!(s.on_tick().is_empty());
        // Losing the class is a change too.
        assert_eq!(
            s.on_state(state(Corner::FL, 7, None)).map(|x| x.seq),
            Some(7)
        );
    }

    #[test]
    fn road_decimated_on_drive_time() {
        let mut s = Scheduler::new(0.0);
        assert!(s.on_road(road(Corner::FL, 0.0)).is_none());
        let mut s = Scheduler::new(20.0);
        let published: Vec<f64> = (0..200)
            .map(|i| i as f64 * 0.005)
            .filter(|&t| s.on_road(road(Corner::RR, t)).is_some())
            .collect();
        // 1 s of 200 Hz estimates at 20 Hz: every 10th.
        assert_eq!(published.len(), 20);
        assert!((published[1] - 0.05).abs() < 1e-12);
        // Time going back (a new drive) publishes at once.
        assert!(s.on_road(road(Corner::RR, 0.0)).is_some());
    }

    #[tokio::test]
    async fn hub_flushes_pending_on_shutdown() {
        let mut config = GatewayConfig::default();
        config.zenoh.state_hz = 0.0;
        let (settings_tx, _settings_rx) = mpsc::channel(1);
        let shared = Shared::new("car-1", config, settings_tx);
        let (in_tx, in_rx) = mpsc::channel(16);
        let (out_tx, mut out_rx) = mpsc::channel(16);
        let (stop_tx, stop_rx) = watch::channel(false);
        for seq in 1..=3 {
            in_tx
                .send(Input::State(state(Corner::RL, seq, Some(IsoClass::B))))
                .await
                .unwrap();
        }
        let hub = tokio::spawn(run_hub(shared.clone(), in_rx, out_tx, stop_rx));
        // The first state is published at once.
        let first = tokio::time::timeout(Duration::from_secs(10), out_rx.recv())
            .await
            .unwrap()
            .unwrap();
        assert!(matches!(first, Outgoing::State(s) if s.seq == 1));
        stop_tx.send(true).unwrap();
        tokio::time::timeout(Duration::from_secs(10), hub)
            .await
            .unwrap()
            .unwrap();
        let mut rest = Vec::new();
        while let Ok(o) = out_rx.try_recv() {
            rest.push(o);
        }
        assert!(
            matches!(rest.as_slice(), [Outgoing::State(s)] if s.seq == 3),
            "{rest:?}"
        );
        assert_eq!(shared.states().len(), 1);
        assert_eq!(shared.states()[0].seq, 3);
    }
}
