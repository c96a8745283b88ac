//! iceoryx2 set-up shared by every roadprof process: the node (with an optional prefix/root
//! for isolation), data publishers and subscribers paired with their wake-up events, the
//! heartbeat stream and the live-settings request-response ports.
//!
//! Every service is opened with the QoS of [`roadprof_proto::qos`], so whichever process comes
//! first creates it with the same settings and every later one opens it. Ports are `!Send`:
//! each process keeps them on one thread.

use std::fmt::Debug;
use std::time::{Duration, Instant};

use iceoryx2::active_request::ActiveRequest;
use iceoryx2::port::BackpressureAction;
use iceoryx2::port::client::Client;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::server::Server;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use roadprof_proto::{
    CornerSample, EVENT_ID_MAX, EVENT_NEW_DATA, Heartbeat, PositionFix, RearPreview, RoadEstimate,
    RoadState, SegmentRecord, ServiceKind, SettingsRequest, SettingsResponse, VehicleState, names,
    qos,
};
use thiserror::Error;

use crate::clock::monotonic_ns;
use crate::config::IpcConfig;

/// The iceoryx2 service variant roadprof uses (inter-process, single-threaded ports).
pub type Svc = ipc::Service;

/// An iceoryx2 operation that failed, with what was being done.
#[derive(Debug, Error)]
#[error("{what}: {cause}")]
pub struct IpcError {
    /// What was being done (e.g. "open service roadprof/car/samples").
    pub what: String,
    /// iceoryx2's error, formatted.
    pub cause: String,
}

impl IpcError {
    /// Wraps any iceoryx2 error.
    pub fn new(what: impl Into<String>, cause: impl Debug) -> IpcError {
        IpcError {
            what: what.into(),
            cause: format!("{cause:?}"),
        }
    }
}

/// Maps a log-level name to iceoryx2's.
pub fn parse_log_level(s: &str) -> Option<LogLevel> {
    Some(match s {
        "trace" => LogLevel::Trace,
        "debug" => LogLevel::Debug,
        "info" => LogLevel::Info,
        "warn" => LogLevel::Warn,
        "error" => LogLevel::Error,
        "fatal" => LogLevel::Fatal,
        _ => return None,
    })
}

/// A wire message: stamped with its publish time by [`DataPublisher::send`].
pub trait Message: Debug + Copy + ZeroCopySend + 'static {
    /// `seq`.
    fn seq(&self) -> u64;
    /// Sets `seq` (a stage's output carries the `seq` of the sample it describes).
    fn set_seq(&mut self, seq: u64);
    /// True for an end-of-drive marker (never for messages that have none).
    fn is_end_of_drive(&self) -> bool;
    /// Sets `t_ns`.
    fn set_t_ns(&mut self, t_ns: u64);
    /// `t_ns`.
    fn t_ns(&self) -> u64;
    /// The corner byte (0 for messages that have none).
    fn corner_byte(&self) -> u8;
    /// Acquisition publish time of the sample that produced this message, if it carries one.
    fn source_t_ns(&self) -> Option<u64> {
        None
    }
}

macro_rules! impl_message {
    ($t:ty, $corner:expr, $end:expr, source) => {
        impl_message!(@impl $t, $corner, $end, fn source_t_ns(&self) -> Option<u64> { Some(self.source_t_ns) });
    };
    ($t:ty, $corner:expr, $end:expr) => {
        impl_message!(@impl $t, $corner, $end,);
    };
    (@impl $t:ty, $corner:expr, $end:expr, $($extra:tt)*) => {
        impl Message for $t {
            fn seq(&self) -> u64 {
                self.seq
            }
            fn set_seq(&mut self, seq: u64) {
                self.seq = seq;
            }
            fn is_end_of_drive(&self) -> bool {
                #[allow(clippy::redundant_closure_call)]
                ($end)(self)
            }
            fn set_t_ns(&mut self, t_ns: u64) {
                self.t_ns = t_ns;
            }
            fn t_ns(&self) -> u64 {
                self.t_ns
            }
            fn corner_byte(&self) -> u8 {
                #[allow(clippy::redundant_closure_call)]
                ($corner)(self)
            }
            $($extra)*
        }
    };
}
impl_message!(
    CornerSample,
    |m: &CornerSample| m.corner,
    CornerSample::is_end_of_drive
);
impl_message!(
    RoadEstimate,
    |m: &RoadEstimate| m.corner,
    RoadEstimate::is_end_of_drive,
    source
);
impl_message!(
    RoadState,
    |m: &RoadState| m.corner,
    RoadState::is_end_of_drive,
    source
);
impl_message!(Heartbeat, |_m: &Heartbeat| 0, |_m: &Heartbeat| false);
impl_message!(
    RearPreview,
    |m: &RearPreview| m.corner,
    RearPreview::is_end_of_drive,
    source
);
impl_message!(
    SegmentRecord,
    |m: &SegmentRecord| m.corner,
    SegmentRecord::is_end_of_drive
);
impl_message!(
    PositionFix,
    |_m: &PositionFix| 0,
    PositionFix::is_end_of_drive
);
impl_message!(
    VehicleState,
    |m: &VehicleState| m.corner,
    VehicleState::is_end_of_drive,
    source
);

/// Quality of service of one publish-subscribe service.
#[derive(Debug, Clone, Copy)]
struct Qos {
    history: usize,
    buffer: usize,
    max_publishers: usize,
    max_subscribers: usize,
    safe_overflow: bool,
}

/// Data streams: no history, 1 s buffers; safe overflow off so that the publisher's
/// backpressure strategy decides (drop for that subscriber, or wait in lossless mode).
const DATA_QOS: Qos = Qos {
    history: qos::DATA_HISTORY,
    buffer: qos::DATA_SUBSCRIBER_BUFFER,
    max_publishers: qos::DATA_MAX_PUBLISHERS,
    max_subscribers: qos::DATA_MAX_SUBSCRIBERS,
    safe_overflow: false,
};

/// Heartbeats: a short history for late joiners; the oldest is overwritten when full.
const HEARTBEAT_QOS: Qos = Qos {
    history: qos::HEARTBEAT_HISTORY,
    buffer: qos::HEARTBEAT_SUBSCRIBER_BUFFER,
    max_publishers: qos::HEARTBEAT_MAX_PUBLISHERS,
    max_subscribers: qos::HEARTBEAT_MAX_SUBSCRIBERS,
    safe_overflow: true,
};

/// How a publisher treats a subscriber whose buffer is full.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Flow {
    /// Drop the message for that subscriber (it sees a `seq` gap); never wait.
    Realtime,
    /// Wait for that subscriber up to the timeout, then drop for it.
    Lossless(Duration),
}

/// One process's iceoryx2 node plus the vehicle whose services it uses.
pub struct Ipc {
    node: Node<Svc>,
    vehicle: String,
}

impl Ipc {
    /// Creates the node `node_name` for `vehicle` (creating a node also removes the resources
    /// of dead nodes, e.g. of a SIGKILLed predecessor). Registers SIGINT/SIGTERM handling.
    pub fn new(cfg: &IpcConfig, vehicle: &str, node_name: &str) -> Result<Ipc, IpcError> {
        if let Some(level) = parse_log_level(&cfg.log_level) {
            set_log_level(level);
        }
        roadprof_proto::check_vehicle_id(vehicle).map_err(|e| IpcError::new("vehicle id", e))?;
        let mut config = if cfg.config_file.is_empty() {
            Config::default()
        } else {
            let path = FilePath::new(cfg.config_file.as_bytes())
                .map_err(|e| IpcError::new(format!("config path {}", cfg.config_file), e))?;
            Config::from_file(&path)
                .map_err(|e| IpcError::new(format!("read {}", cfg.config_file), e))?
        };
        if !cfg.prefix.is_empty() {
            config.global.prefix = FileName::new(cfg.prefix.as_bytes())
                .map_err(|e| IpcError::new(format!("prefix '{}'", cfg.prefix), e))?;
        }
        if !cfg.root_path.is_empty() {
            let root = Path::new(cfg.root_path.as_bytes())
                .map_err(|e| IpcError::new(format!("root path '{}'", cfg.root_path), e))?;
            config.global.set_root_path(&root);
        }
        let name = NodeName::new(node_name).map_err(|e| IpcError::new("node name", e))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<Svc>()
            .map_err(|e| IpcError::new("create iceoryx2 node", e))?;
        Ok(Ipc {
            node,
            vehicle: vehicle.to_string(),
        })
    }

    /// The node.
    pub fn node(&self) -> &Node<Svc> {
        &self.node
    }

    /// The vehicle id.
    pub fn vehicle(&self) -> &str {
        &self.vehicle
    }

    /// True once SIGINT/SIGTERM was received (checks without sleeping).
    pub fn stop_requested(&self) -> bool {
        self.node.wait(Duration::ZERO).is_err()
    }

    /// Sleeps up to `d`; false if a termination signal arrived.
    pub fn sleep(&self, d: Duration) -> bool {
        self.node.wait(d).is_ok()
    }

    /// A WaitSet that returns on SIGINT/SIGTERM.
    pub fn waitset(&self) -> Result<WaitSet<Svc>, IpcError> {
        WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<Svc>()
            .map_err(|e| IpcError::new("create waitset", e))
    }

    fn service_name(name: &str) -> Result<ServiceName, IpcError> {
        ServiceName::new(name).map_err(|e| IpcError::new(format!("service name {name}"), e))
    }

    fn pubsub<T: Message>(
        &self,
        name: &str,
        q: Qos,
    ) -> Result<PubSubFactory<Svc, T, ()>, IpcError> {
        self.node
            .service_builder(&Self::service_name(name)?)
            .publish_subscribe::<T>()
            .history_size(q.history)
            .subscriber_max_buffer_size(q.buffer)
            .max_publishers(q.max_publishers)
            .max_subscribers(q.max_subscribers)
            .max_nodes(qos::MAX_NODES)
            .enable_safe_overflow(q.safe_overflow)
            .open_or_create()
            .map_err(|e| IpcError::new(format!("open service {name}"), e))
    }

    fn event(
        &self,
        name: &str,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<Svc>, IpcError> {
        self.node
            .service_builder(&Self::service_name(name)?)
            .event()
            .max_notifiers(qos::EVENT_MAX_NOTIFIERS)
            .max_listeners(qos::EVENT_MAX_LISTENERS)
            .max_nodes(qos::MAX_NODES)
            .event_id_max_value(EVENT_ID_MAX)
            .open_or_create()
            .map_err(|e| IpcError::new(format!("open event {name}"), e))
    }

    fn make_publisher<T: Message>(
        &self,
        name: &str,
        q: Qos,
        flow: Flow,
    ) -> Result<DataPublisher<T>, IpcError> {
        let service = self.pubsub::<T>(name, q)?;
        let builder = service.publisher_builder().max_loaned_samples(4);
        let builder = match flow {
            Flow::Realtime => builder.backpressure_strategy(BackpressureStrategy::DiscardData),
            Flow::Lossless(timeout) => builder
                .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
                .set_backpressure_handler(move |info: &iceoryx2::port::BackpressureInfo| {
                    if info.elapsed_time >= timeout {
                        BackpressureAction::DiscardData
                    } else {
                        // Waiting for a slower consumer on 2 cores: give it the CPU.
                        if info.retries > 64 {
                            std::thread::sleep(Duration::from_micros(50));
                        } else {
                            std::thread::yield_now();
                        }
                        BackpressureAction::Retry
                    }
                }),
        };
        let publisher = builder
            .create()
            .map_err(|e| IpcError::new(format!("create publisher on {name}"), e))?;
        let notifier = self
            .event(name)?
            .notifier_builder()
            .create()
            .map_err(|e| IpcError::new(format!("create notifier on {name}"), e))?;
        // A subscriber connects to a publisher that appeared after it only when it next
        // receives; until then a full buffer is dropped for it even in lossless flow. Wake the
        // subscribers now so that they connect before the first burst (`send` wakes them again
        // on its first message).
        notifier
            .notify_with_custom_event_id(EventId::new(EVENT_NEW_DATA))
            .map_err(|e| IpcError::new(format!("notify on {name}"), e))?;
        Ok(DataPublisher {
            service,
            publisher,
            notifier,
            unnotified: 0,
            sent: 0,
            errors: 0,
        })
    }

    fn make_subscriber<T: Message>(
        &self,
        name: &str,
        q: Qos,
    ) -> Result<DataSubscriber<T>, IpcError> {
        let service = self.pubsub::<T>(name, q)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(q.buffer)
            .create()
            .map_err(|e| IpcError::new(format!("create subscriber on {name}"), e))?;
        let listener = self
            .event(name)?
            .listener_builder()
            .create()
            .map_err(|e| IpcError::new(format!("create listener on {name}"), e))?;
        Ok(DataSubscriber {
            _service: service,
            subscriber,
            listener,
        })
    }

    /// Publisher of a per-corner data stream (`names::samples(..)` etc.).
    pub fn publisher<T: Message>(
        &self,
        name: &str,
        flow: Flow,
    ) -> Result<DataPublisher<T>, IpcError> {
        self.make_publisher(name, DATA_QOS, flow)
    }

    /// Subscriber of a per-corner data stream.
    pub fn subscriber<T: Message>(&self, name: &str) -> Result<DataSubscriber<T>, IpcError> {
        self.make_subscriber(name, DATA_QOS)
    }

    /// This vehicle's heartbeat publisher for `kind`.
    pub fn heartbeat_publisher(
        &self,
        kind: ServiceKind,
        corners: usize,
    ) -> Result<HeartbeatPublisher, IpcError> {
        let publisher = self.make_publisher(
            &names::heartbeat(&self.vehicle),
            HEARTBEAT_QOS,
            Flow::Realtime,
        )?;
        let now = monotonic_ns();
        Ok(HeartbeatPublisher {
            publisher,
            beat: Heartbeat {
                started_ns: now,
                pid: std::process::id(),
                service: kind as u8,
                corners: corners.min(roadprof_proto::MAX_CORNERS) as u8,
                ..Heartbeat::default()
            },
            last: None,
        })
    }

    /// This vehicle's heartbeat subscriber.
    pub fn heartbeat_subscriber(&self) -> Result<DataSubscriber<Heartbeat>, IpcError> {
        self.make_subscriber(&names::heartbeat(&self.vehicle), HEARTBEAT_QOS)
    }

    fn settings_service(
        &self,
        kind: ServiceKind,
    ) -> Result<
        iceoryx2::service::port_factory::request_response::PortFactory<
            Svc,
            SettingsRequest,
            (),
            SettingsResponse,
            (),
        >,
        IpcError,
    > {
        let name = names::settings(&self.vehicle, kind.name());
        self.node
            .service_builder(&Self::service_name(&name)?)
            .request_response::<SettingsRequest, SettingsResponse>()
            .max_clients(qos::SETTINGS_MAX_CLIENTS)
            .max_servers(qos::SETTINGS_MAX_SERVERS)
            .max_nodes(qos::MAX_NODES)
            .open_or_create()
            .map_err(|e| IpcError::new(format!("open service {name}"), e))
    }

    /// The live-settings server of `kind` (one per service process).
    pub fn settings_server(&self, kind: ServiceKind) -> Result<SettingsServer, IpcError> {
        let name = names::settings(&self.vehicle, kind.name());
        let server = self
            .settings_service(kind)?
            .server_builder()
            .create()
            .map_err(|e| IpcError::new(format!("create server on {name}"), e))?;
        let listener = self
            .event(&name)?
            .listener_builder()
            .create()
            .map_err(|e| IpcError::new(format!("create listener on {name}"), e))?;
        Ok(SettingsServer { server, listener })
    }

    /// A live-settings client of `kind`.
    pub fn settings_client(&self, kind: ServiceKind) -> Result<SettingsClient<'_>, IpcError> {
        let name = names::settings(&self.vehicle, kind.name());
        let client = self
            .settings_service(kind)?
            .client_builder()
            .create()
            .map_err(|e| IpcError::new(format!("create client on {name}"), e))?;
        let notifier = self
            .event(&name)?
            .notifier_builder()
            .create()
            .map_err(|e| IpcError::new(format!("create notifier on {name}"), e))?;
        Ok(SettingsClient {
            ipc: self,
            client,
            notifier,
            seq: 0,
        })
    }
}

/// A publisher plus the notifier that wakes its subscribers.
pub struct DataPublisher<T: Message> {
    service: PubSubFactory<Svc, T, ()>,
    publisher: Publisher<Svc, T, ()>,
    notifier: Notifier<Svc>,
    /// Messages sent since subscribers were last woken.
    unnotified: usize,
    /// Messages sent so far.
    sent: u64,
    errors: u64,
}

/// A long burst wakes its subscribers every this many messages, not only at its end: a
/// lossless publisher that fills a subscriber's buffer would otherwise wait for a consumer it
/// never woke (which then only drains on its own timer), and the waits add up along the
/// pipeline until the lossless timeout drops messages. A small fraction of the subscriber
/// buffer keeps the wake-ups cheap (one per this many messages) and the consumer ahead.
const NOTIFY_EVERY: usize = qos::DATA_SUBSCRIBER_BUFFER / 16;

impl<T: Message> DataPublisher<T> {
    /// Stamps `t_ns` and sends (zero-copy loan); call [`DataPublisher::flush`] after a burst
    /// (a long burst also wakes the subscribers every 256 messages).
    /// A failed send is counted ([`DataPublisher::errors`]) and reported.
    pub fn send(&mut self, mut msg: T) -> Result<(), IpcError> {
        msg.set_t_ns(monotonic_ns());
        let result = self
            .publisher
            .loan_uninit()
            .map_err(|e| IpcError::new("loan sample", e))
            .and_then(|s| {
                s.write_payload(msg)
                    .send()
                    .map_err(|e| IpcError::new("send sample", e))
            });
        self.unnotified += 1;
        if result.is_err() {
            self.errors += 1;
        }
        result?;
        self.sent += 1;
        if self.unnotified >= NOTIFY_EVERY || self.sent == 1 {
            self.flush()?;
        }
        Ok(())
    }

    /// Wakes the subscribers if anything was sent since the last flush.
    pub fn flush(&mut self) -> Result<(), IpcError> {
        if self.unnotified == 0 {
            return Ok(());
        }
        self.unnotified = 0;
        self.notifier
            .notify_with_custom_event_id(EventId::new(EVENT_NEW_DATA))
            .map(|_| ())
            .map_err(|e| IpcError::new("notify", e))
    }

    /// Subscribers currently connected to the service.
    pub fn subscribers(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }

    /// Failed sends so far.
    pub fn errors(&self) -> u64 {
        self.errors
    }
}

/// A subscriber plus the listener its publishers notify.
pub struct DataSubscriber<T: Message> {
    _service: PubSubFactory<Svc, T, ()>,
    subscriber: Subscriber<Svc, T, ()>,
    listener: Listener<Svc>,
}

impl<T: Message> DataSubscriber<T> {
    /// The listener, to attach to a WaitSet.
    pub fn listener(&self) -> &Listener<Svc> {
        &self.listener
    }

    /// Consumes the pending wake-ups, then hands every buffered message to `f`, in order.
    /// Wake-ups are consumed first: a message that arrives meanwhile brings its own.
    pub fn drain(&self, f: impl FnMut(&T)) -> Result<usize, IpcError> {
        self.listener
            .try_wait(|_| {})
            .map_err(|e| IpcError::new("consume wake-ups", e))?;
        self.receive_each(f)
    }

    /// Hands every buffered message to `f`, in order, leaving the wake-ups for the next
    /// [`DataSubscriber::drain`]: cheap enough to call per message of another stream, to
    /// catch up with this one in the middle of a long drain of that one.
    pub fn receive_each(&self, mut f: impl FnMut(&T)) -> Result<usize, IpcError> {
        let mut n = 0;
        loop {
            match self.subscriber.receive() {
                Ok(Some(sample)) => {
                    n += 1;
                    f(sample.payload());
                }
                Ok(None) => return Ok(n),
                Err(e) => return Err(IpcError::new("receive", e)),
            }
        }
    }

    /// Attaches this subscriber's wake-up event to `waitset` (`what` names it in an error).
    pub fn attach<'w>(
        &'w self,
        waitset: &'w WaitSet<Svc>,
        what: &str,
    ) -> Result<WaitSetGuard<'w, 'w, Svc>, IpcError> {
        waitset
            .attach_notification(&self.listener)
            .map_err(|e| IpcError::new(format!("attach {what}"), e))
    }

    /// Waits up to `timeout` for a wake-up (for simple clients without a WaitSet).
    pub fn wait(&self, timeout: Duration) -> Result<(), IpcError> {
        self.listener
            .timed_wait(|_| {}, timeout)
            .map(|_| ())
            .map_err(|e| IpcError::new("wait", e))
    }
}

/// Attaches the heartbeat period ([`qos::HEARTBEAT_PERIOD_MS`]) to `waitset`.
pub fn attach_heartbeat_tick(
    waitset: &WaitSet<Svc>,
) -> Result<WaitSetGuard<'_, 'static, Svc>, IpcError> {
    waitset
        .attach_interval(Duration::from_millis(qos::HEARTBEAT_PERIOD_MS))
        .map_err(|e| IpcError::new("attach heartbeat interval", e))
}

/// Heartbeat publisher: the counters live in `beat`; [`HeartbeatPublisher::publish`] stamps and sends.
pub struct HeartbeatPublisher {
    publisher: DataPublisher<Heartbeat>,
    /// The counters and state to send next.
    pub beat: Heartbeat,
    last: Option<Instant>,
}

impl HeartbeatPublisher {
    /// Sends the heartbeat now.
    pub fn publish(&mut self) -> Result<(), IpcError> {
        self.beat.seq += 1;
        self.last = Some(Instant::now());
        let beat = self.beat;
        self.publisher.send(beat)?;
        self.publisher.flush()
    }

    /// Sends if the heartbeat period has passed since the last one.
    pub fn maybe_publish(&mut self) -> Result<(), IpcError> {
        let due = self.last.is_none_or(|t| {
            t.elapsed() >= Duration::from_millis(roadprof_proto::qos::HEARTBEAT_PERIOD_MS)
        });
        if due { self.publish() } else { Ok(()) }
    }
}

/// The live-settings server of one service.
pub struct SettingsServer {
    server: Server<Svc, SettingsRequest, (), SettingsResponse, ()>,
    listener: Listener<Svc>,
}

impl SettingsServer {
    /// The listener clients notify, to attach to a WaitSet.
    pub fn listener(&self) -> &Listener<Svc> {
        &self.listener
    }

    /// Consumes the clients' wake-ups (the requests themselves stay queued until taken).
    pub fn consume_wakeups(&self) -> Result<(), IpcError> {
        self.listener
            .try_wait(|_| {})
            .map_err(|e| IpcError::new("consume wake-ups", e))?;
        Ok(())
    }

    /// The next request waiting, if any; it is answered through [`SettingsCall::answer`], now
    /// or later (a request held unanswered keeps the ones behind it queued).
    pub fn next_call(&self) -> Result<Option<SettingsCall>, IpcError> {
        let active = self
            .server
            .receive()
            .map_err(|e| IpcError::new("receive request", e))?;
        Ok(active.map(|active| SettingsCall {
            request: *active.payload(),
            active,
        }))
    }
}

/// One live-settings request received by a [`SettingsServer`], to be answered once.
pub struct SettingsCall {
    request: SettingsRequest,
    active: ActiveRequest<Svc, SettingsRequest, (), SettingsResponse, ()>,
}

impl SettingsCall {
    /// The request.
    pub fn request(&self) -> &SettingsRequest {
        &self.request
    }

    /// Sends `resp` to the client (stamped with the request's `seq` and the time now).
    pub fn answer(self, mut resp: SettingsResponse) -> Result<(), IpcError> {
        resp.seq = self.request.seq;
        resp.t_ns = monotonic_ns();
        self.active
            .send_copy(resp)
            .map_err(|e| IpcError::new("send response", e))?;
        Ok(())
    }
}

/// A live-settings client.
pub struct SettingsClient<'a> {
    ipc: &'a Ipc,
    client: Client<Svc, SettingsRequest, (), SettingsResponse, ()>,
    notifier: Notifier<Svc>,
    seq: u64,
}

impl SettingsClient<'_> {
    /// Sends `req` and waits up to `timeout` for the answer.
    pub fn call(
        &mut self,
        mut req: SettingsRequest,
        timeout: Duration,
    ) -> Result<SettingsResponse, IpcError> {
        self.seq += 1;
        req.seq = self.seq;
        req.t_ns = monotonic_ns();
        let deadline = Instant::now() + timeout;
        // The server may not be connected yet right after start: retry the send until then.
        let pending = loop {
            let pending = self
                .client
                .send_copy(req)
                .map_err(|e| IpcError::new("send request", e))?;
            if pending.number_of_server_connections() > 0 {
                break pending;
            }
            if Instant::now() >= deadline {
                return Err(IpcError::new("settings", "no settings server is running"));
            }
            if !self.ipc.sleep(Duration::from_millis(5)) {
                return Err(IpcError::new("settings", "interrupted"));
            }
        };
        self.notifier
            .notify_with_custom_event_id(EventId::new(EVENT_NEW_DATA))
            .map_err(|e| IpcError::new("notify settings server", e))?;
        loop {
            if let Some(r) = pending
                .receive()
                .map_err(|e| IpcError::new("receive response", e))?
            {
                return Ok(*r.payload());
            }
            if Instant::now() >= deadline {
                return Err(IpcError::new("settings", "no answer before the timeout"));
            }
            if !self.ipc.sleep(Duration::from_millis(1)) {
                return Err(IpcError::new("settings", "interrupted"));
            }
        }
    }
}
