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

use iceoryx2::prelude::*;
use roadprof_proto::{
    Corner, MAX_CORNERS, ServiceKind, SettingsRequest, SettingsResponse, heartbeat_state,
};

use crate::ipc::{Flow, Ipc, IpcError, Message};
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
    /// Handles a live-settings request between samples; outputs flushed by a rebuild go to `out`.
    fn settings(
        &mut self,
        req: &SettingsRequest,
        out: &mut dyn FnMut(Self::Out),
    ) -> SettingsResponse;
}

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
}

/// Why the loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stopped {
    /// SIGTERM/SIGINT.
    Signal,
    /// [`StagePorts::stop`] was set.
    Requested,
}

/// Runs `stage` until a termination signal.
pub fn run_stage<S: Stage>(
    ipc: &Ipc,
    ports: &StagePorts,
    stage: &mut S,
) -> Result<Stopped, IpcError> {
    // Output and heartbeat first: downstream may already be waiting.
    let mut publisher = ipc.publisher::<S::Out>(ports.output, ports.flow)?;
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

    let mut tracker = SeqTracker::default();
    let mut failure: Option<IpcError> = None;
    let mut bad_corner = 0u64;
    let mut last_send_error: u64 = 0;
    let mut requested = false;

    let mut on_event = |id: WaitSetAttachmentId<crate::ipc::Svc>| {
        let data = id.has_event_from(&data_guard);
        let ticked = id.has_event_from(&tick);
        if data || ticked {
            let beat = &mut heartbeat.beat;
            let drained = subscriber.drain(|msg| {
                let Ok(corner) = Corner::try_from(msg.corner_byte()) else {
                    bad_corner += 1;
                    return;
                };
                let c = corner.index();
                tracker.observe(c, msg.seq());
                beat.received[c] += 1;
                if stage.is_invalid(msg) {
                    beat.invalid[c] += 1;
                }
                stage.push(corner, msg, &mut |o| {
                    if publisher.send(o).is_ok() {
                        beat.published[c] += 1;
                    }
                });
            });
            beat.lost = tracker.lost;
            if let Err(e) = drained {
                log::warn(&format!("input: {e}"));
            }
            if let Err(e) = publisher.flush() {
                log::warn(&format!("output: {e}"));
            }
        }
        if id.has_event_from(&settings_guard) || ticked {
            let beat = &mut heartbeat.beat;
            let served = settings.serve(|req| {
                let mut flushed = [0u64; MAX_CORNERS];
                let resp = stage.settings(req, &mut |o| {
                    let c = usize::from(o.corner_byte()).min(MAX_CORNERS - 1);
                    if publisher.send(o).is_ok() {
                        flushed[c] += 1;
                    }
                });
                for (p, f) in beat.published.iter_mut().zip(flushed) {
                    *p += f;
                }
                let before = beat.settings_changes;
                beat.settings_changes = resp.changes;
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
                resp
            });
            if let Err(e) = served {
                log::warn(&format!("settings: {e}"));
            }
            if let Err(e) = publisher.flush() {
                log::warn(&format!("output: {e}"));
            }
        }
        if ticked {
            heartbeat.beat.publish_errors = publisher.errors();
            if publisher.errors() > last_send_error {
                log::warn(&format!("{} failed sends so far", publisher.errors()));
                last_send_error = publisher.errors();
            }
            if let Err(e) = heartbeat.publish() {
                failure.get_or_insert(e);
                return CallbackProgression::Stop;
            }
            if ports.stop.is_some_and(|s| s.load(Ordering::Relaxed)) {
                requested = true;
                return CallbackProgression::Stop;
            }
        }
        CallbackProgression::Continue
    };
    let result = loop {
        match waitset.wait_and_process(&mut on_event) {
            // A wait interrupted by a signal that is not a termination request (SIGCONT,
            // SIGWINCH, ...) is not a reason to stop.
            Err(_) if !ipc.stop_requested() => continue,
            other => break other,
        }
    };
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
