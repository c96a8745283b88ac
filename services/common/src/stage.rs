//! The event loop of a processing service (observer, classifier): one input stream in, one
//! output stream out, heartbeats and live settings, woken by a WaitSet.
//!
//! The loop sleeps in an iceoryx2 WaitSet on three attachments: the input's wake-up event
//! (the publisher notifies when it appears, after each burst and every few hundred messages
//! within one), the settings event (clients notify after a request) and a heartbeat interval.
//! On a data wake-up it drains every buffered message, processes each (per corner, in order)
//! and publishes the outputs, then notifies downstream. Settings are handled between two drains, i.e. between samples. SIGINT/SIGTERM end
//! the wait; the ports and the node are dropped on return, which removes their shared memory.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use roadprof_proto::{
    Corner, MAX_CORNERS, ServiceKind, SettingsRequest, SettingsResponse, heartbeat_state,
};

use crate::ipc::{DataSubscriber, Flow, Ipc, IpcError, Message, SettingsCall, SettingsServer};
use crate::log;
use crate::seq::SeqTracker;

/// What a processing service does with its messages.
pub trait Stage {
    /// Input message.
    type In: Message;
    /// Output message.
    type Out: Message;
    /// Processes one input of `corner`; calls `out` for every output it produces, in order.
    fn push(&mut self, corner: Corner, input: &Self::In, out: &mut dyn FnMut(Self::Out));
    /// True when the input carries a missing/invalid observation (counted).
    fn is_invalid(&self, input: &Self::In) -> bool;
    /// Handles a live-settings request between samples: answers it at once (outputs flushed by
    /// a rebuild go to `out`), or starts the work it needs off the sample path and answers it
    /// later through [`Stage::poll_settings`].
    fn settings(&mut self, req: &SettingsRequest, out: &mut dyn FnMut(Self::Out))
    -> SettingsAnswer;
    /// The answer to the request [`Stage::settings`] deferred, once its work is done (a change
    /// is applied here, between two samples; flushed outputs go to `out`); `None` while it is
    /// still being worked on. Called after every wake-up while a request is deferred.
    fn poll_settings(&mut self, _out: &mut dyn FnMut(Self::Out)) -> Option<SettingsResponse> {
        None
    }
}

/// How a [`Stage`] answers a live-settings request.
#[derive(Debug)]
// Returned once per request and never stored: boxing the answer would only add an allocation.
#[allow(clippy::large_enum_variant)]
pub enum SettingsAnswer {
    /// Answered at once.
    Now(SettingsResponse),
    /// Being worked on off the sample path; [`Stage::poll_settings`] answers it. Later requests
    /// wait in the queue until then.
    Later,
}

/// While a deferred settings request is being worked on, the loop looks for its answer at
/// least this often (besides after every wake-up by data).
const DEFERRED_POLL: Duration = Duration::from_millis(5);

/// Where a stage reads and writes.
pub struct StagePorts<'a> {
    /// Service kind (heartbeats, settings service name).
    pub kind: ServiceKind,
    /// Input service name.
    pub input: &'a str,
    /// Output service name.
    pub output: &'a str,
    /// Corners handled.
    pub corners: usize,
    /// Output flow.
    pub flow: Flow,
    /// Stop when this is set (checked on every heartbeat tick), besides SIGINT/SIGTERM: for a
    /// stage run inside another process.
    pub stop: Option<&'a AtomicBool>,
    /// Poll the input in a spin loop instead of sleeping until it wakes the service
    /// (`[realtime] busy_poll`): no wake-up latency, one core kept busy.
    pub busy_poll: bool,
}

/// Why the loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stopped {
    /// SIGTERM/SIGINT.
    Signal,
    /// [`StagePorts::stop`] was set.
    Requested,
}

/// The loop's own state between wake-ups.
struct LoopState<'p, O: Message> {
    publisher: crate::ipc::DataPublisher<O>,
    heartbeat: crate::ipc::HeartbeatPublisher,
    settings: &'p SettingsServer,
    tracker: SeqTracker,
    failure: Option<IpcError>,
    bad_corner: u64,
    last_send_error: u64,
    requested: bool,
    /// A settings request the stage is working on, to answer once it is done.
    deferred: Option<SettingsCall>,
}

impl<O: Message> LoopState<'_, O> {
    /// Publishes `o`, counted as published on its corner.
    fn send(publisher: &mut crate::ipc::DataPublisher<O>, published: &mut [u64], o: O) {
        let c = usize::from(o.corner_byte()).min(MAX_CORNERS - 1);
        if publisher.send(o).is_ok() {
            published[c] += 1;
        }
    }

    /// Sends `resp` to `call`, logs what it says, and records the change count.
    fn answer(&mut self, call: SettingsCall, resp: SettingsResponse) {
        let before = self.heartbeat.beat.settings_changes;
        self.heartbeat.beat.settings_changes = resp.changes;
        let req = call.request();
        if resp.status != roadprof_proto::settings_status::OK {
            log::info(&format!(
                "settings refused: {} (change {})",
                resp.message(),
                req.doc()
            ));
        } else if resp.changes > before {
            log::info(&format!(
                "settings applied (change {}): {}",
                resp.changes,
                req.doc()
            ));
        }
        if let Err(e) = call.answer(resp) {
            log::warn(&format!("settings: {e}"));
        }
    }

    /// Takes the waiting settings requests in order, while the stage answers them at once.
    fn serve_settings<S: Stage<Out = O>>(&mut self, stage: &mut S) {
        if let Err(e) = self.settings.consume_wakeups() {
            log::warn(&format!("settings: {e}"));
        }
        while self.deferred.is_none() {
            let call = match self.settings.next_call() {
                Ok(Some(call)) => call,
                Ok(None) => break,
                Err(e) => {
                    log::warn(&format!("settings: {e}"));
                    break;
                }
            };
            let (publisher, published) = (&mut self.publisher, &mut self.heartbeat.beat.published);
            match stage.settings(call.request(), &mut |o| Self::send(publisher, published, o)) {
                SettingsAnswer::Now(resp) => self.answer(call, resp),
                SettingsAnswer::Later => self.deferred = Some(call),
            }
        }
        self.flush();
    }

    /// Answers the deferred request once the stage has done its work, then serves the requests
    /// that waited behind it.
    fn poll_deferred<S: Stage<Out = O>>(&mut self, stage: &mut S) {
        if self.deferred.is_none() {
            return;
        }
        let (publisher, published) = (&mut self.publisher, &mut self.heartbeat.beat.published);
        let Some(resp) = stage.poll_settings(&mut |o| Self::send(publisher, published, o)) else {
            return;
        };
        if let Some(call) = self.deferred.take() {
            self.answer(call, resp);
        }
        self.serve_settings(stage);
    }

    fn flush(&mut self) {
        if let Err(e) = self.publisher.flush() {
            log::warn(&format!("output: {e}"));
        }
    }

    /// Hands every buffered input to the stage and publishes its outputs; `wakeups` also
    /// consumes the input's wake-up events (a system call: every time in the event loop, once
    /// per [`BUSY_CHECKS`] in a spinning one, which never waits on them). Returns the number of
    /// inputs.
    fn process_input<S: Stage<Out = O>>(
        &mut self,
        subscriber: &DataSubscriber<S::In>,
        stage: &mut S,
        wakeups: bool,
    ) -> usize {
        let beat = &mut self.heartbeat.beat;
        let (tracker, bad_corner, publisher) =
            (&mut self.tracker, &mut self.bad_corner, &mut self.publisher);
        let each = |msg: &S::In| {
            let Ok(corner) = Corner::try_from(msg.corner_byte()) else {
                *bad_corner += 1;
                return;
            };
            let c = corner.index();
            tracker.observe(c, msg.seq());
            beat.received[c] += 1;
            if stage.is_invalid(msg) {
                beat.invalid[c] += 1;
            }
            stage.push(corner, msg, &mut |o| {
                Self::send(publisher, &mut beat.published, o)
            });
        };
        let drained = if wakeups {
            subscriber.drain(each)
        } else {
            subscriber.receive_each(each)
        };
        beat.lost = self.tracker.lost;
        let n = drained.unwrap_or_else(|e| {
            log::warn(&format!("input: {e}"));
            0
        });
        if wakeups || n > 0 {
            self.flush();
        }
        n
    }

    /// The heartbeat tick: the counters out; true when the loop is to stop (a heartbeat that
    /// cannot be sent, or `stop` set).
    fn tick(&mut self, stop: Option<&AtomicBool>) -> bool {
        self.heartbeat.beat.publish_errors = self.publisher.errors();
        if self.publisher.errors() > self.last_send_error {
            log::warn(&format!("{} failed sends so far", self.publisher.errors()));
            self.last_send_error = self.publisher.errors();
        }
        if let Err(e) = self.heartbeat.publish() {
            self.failure.get_or_insert(e);
            return true;
        }
        if stop.is_some_and(|s| s.load(Ordering::Relaxed)) {
            self.requested = true;
            return true;
        }
        false
    }
}

/// Runs `stage` until a termination signal.
pub fn run_stage<S: Stage>(
    ipc: &Ipc,
    ports: &StagePorts,
    stage: &mut S,
) -> Result<Stopped, IpcError> {
    // Output and heartbeat first: downstream may already be waiting.
    let publisher = ipc.publisher::<S::Out>(ports.output, ports.flow)?;
    let mut heartbeat = ipc.heartbeat_publisher(ports.kind, ports.corners)?;
    let settings = ipc.settings_server(ports.kind)?;
    let subscriber = ipc.subscriber::<S::In>(ports.input)?;
    let waitset = ipc.waitset()?;
    let data_guard = subscriber.attach(&waitset, "input")?;
    let settings_guard = waitset
        .attach_notification(settings.listener())
        .map_err(|e| IpcError::new("attach settings", e))?;
    let tick = crate::ipc::attach_heartbeat_tick(&waitset)?;
    heartbeat.publish()?;
    log::info(&format!(
        "ready: {} -> {} ({} corners)",
        ports.input, ports.output, ports.corners
    ));

    let mut st = LoopState {
        publisher,
        heartbeat,
        settings: &settings,
        tracker: SeqTracker::default(),
        failure: None,
        bad_corner: 0,
        last_send_error: 0,
        requested: false,
        deferred: None,
    };

    let result = if ports.busy_poll {
        log::info("real time: busy polling the input (a core kept busy)");
        busy_loop(ipc, ports, &subscriber, stage, &mut st);
        Ok(WaitSetRunResult::StopRequest)
    } else {
        let on_event = |st: &mut LoopState<S::Out>,
                        stage: &mut S,
                        id: WaitSetAttachmentId<crate::ipc::Svc>| {
            let ticked = id.has_event_from(&tick);
            if id.has_event_from(&data_guard) || ticked {
                st.process_input(&subscriber, stage, true);
            }
            if id.has_event_from(&settings_guard) || ticked {
                st.serve_settings(stage);
            }
            if ticked && st.tick(ports.stop) {
                return CallbackProgression::Stop;
            }
            CallbackProgression::Continue
        };
        loop {
            let timeout = if st.deferred.is_some() {
                DEFERRED_POLL
            } else {
                Duration::MAX
            };
            let once = waitset
                .wait_and_process_once_with_timeout(|id| on_event(&mut st, stage, id), timeout);
            match once {
                Ok(WaitSetRunResult::AllEventsHandled) => st.poll_deferred(stage),
                // A wait interrupted by a signal that is not a termination request (SIGCONT,
                // SIGWINCH, ...) is not a reason to stop.
                Ok(WaitSetRunResult::Interrupt) | Err(_) if !ipc.stop_requested() => continue,
                other => break other,
            }
        }
    };
    let LoopState {
        mut heartbeat,
        failure,
        bad_corner,
        requested,
        ..
    } = st;
    heartbeat.beat.state = heartbeat_state::STOPPING;
    let _ = heartbeat.publish();
    if bad_corner > 0 {
        log::warn(&format!(
            "{bad_corner} messages with an unknown corner ignored"
        ));
    }
    if let Some(e) = failure {
        return Err(e);
    }
    match result {
        Ok(_) if requested => Ok(Stopped::Requested),
        Ok(_) => Ok(Stopped::Signal),
        Err(e) => Err(IpcError::new("wait", e)),
    }
}

/// How often a spinning loop looks at settings requests and termination signals (each look is
/// a system call, too costly for every turn).
const BUSY_CHECKS: Duration = Duration::from_millis(1);

/// The loop of [`StagePorts::busy_poll`]: the input is read from shared memory on every turn,
/// never sleeping; settings, signals and a deferred settings answer are looked at every
/// [`BUSY_CHECKS`], heartbeats sent every heartbeat period.
fn busy_loop<S: Stage>(
    ipc: &Ipc,
    ports: &StagePorts,
    subscriber: &DataSubscriber<S::In>,
    stage: &mut S,
    st: &mut LoopState<S::Out>,
) {
    let beat_period = Duration::from_millis(roadprof_proto::qos::HEARTBEAT_PERIOD_MS);
    let start = Instant::now();
    let (mut next_check, mut next_beat) = (start + BUSY_CHECKS, start + beat_period);
    loop {
        let now = Instant::now();
        let check = now >= next_check;
        // The wake-ups the upstream publisher sends are consumed at each check, so they do not
        // pile up in the event's queue.
        if st.process_input(subscriber, stage, check) == 0 {
            std::hint::spin_loop();
        }
        if !check {
            continue;
        }
        next_check = now + BUSY_CHECKS;
        st.serve_settings(stage);
        st.poll_deferred(stage);
        if ipc.stop_requested() {
            return;
        }
        if now >= next_beat {
            next_beat = now + beat_period;
            if st.tick(ports.stop) {
                return;
            }
        }
    }
}
