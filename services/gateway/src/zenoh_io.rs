//! The Zenoh side: a session configured from `[gateway.zenoh]`, one publisher per corner and
//! kind, the queryable answering each corner's latest state, and the liveliness token.
//!
//! Publications come from the hub through a bounded channel; this task owns the publishers so
//! a slow network never blocks the hub (a full channel drops and counts there). State
//! publications use `CongestionControl::Block` so a connected subscriber receives every class
//! change; road estimates, a best-effort stream, use `Drop`.

use std::collections::BTreeMap;
use std::sync::Arc;

use anyhow::{Result, anyhow};
use tokio::sync::mpsc;
use tokio::task::JoinHandle;
use zenoh::Session;
use zenoh::key_expr::KeyExpr;
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;

use crate::hub::{Outgoing, Shared, monotonic_to_unix_ns, unix_now_ns};
use crate::model::Corner;
use roadprof_proto::zenoh::{
    RoadMessage, SegmentMessage, VehicleMessage, WIRE_VERSION, encode_road, encode_segment,
    encode_vehicle, liveliness_key, query_key, road_key, segment_key, state_key, vehicle_key,
};

fn zerr(what: &str) -> impl FnOnce(zenoh::Error) -> anyhow::Error + '_ {
    move |e| anyhow!("zenoh: {what}: {e}")
}

/// The running Zenoh side.
pub struct ZenohSide {
    session: Session,
    token: zenoh::liveliness::LivelinessToken,
    queryable: JoinHandle<()>,
    publisher: JoinHandle<()>,
}

impl std::fmt::Debug for ZenohSide {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ZenohSide").finish_non_exhaustive()
    }
}

/// Opens the session, declares the token and the queryable, and starts publishing what `out`
/// delivers.
pub async fn start(shared: Arc<Shared>, out: mpsc::Receiver<Outgoing>) -> Result<ZenohSide> {
    let config = shared.config.zenoh_config()?;
    let session = zenoh::open(config)
        .await
        .map_err(zerr("opening the session"))?;
    let vehicle = shared.vehicle().to_string();
    let token = session
        .liveliness()
        .declare_token(liveliness_key(&vehicle))
        .await
        .map_err(zerr("declaring the liveliness token"))?;
    let queryable = session
        .declare_queryable(query_key(&vehicle))
        .await
        .map_err(zerr("declaring the queryable"))?;
    let keys: Vec<(Corner, KeyExpr<'static>)> = Corner::ALL
        .into_iter()
        .map(|c| KeyExpr::try_from(state_key(&vehicle, c)).map(|k| (c, k)))
        .collect::<Result<_, _>>()
        .map_err(zerr("state key"))?;
    let q_shared = shared.clone();
    let queryable = tokio::spawn(async move {
        while let Ok(query) = queryable.recv_async().await {
            for s in q_shared.states() {
                let Some((_, key)) = keys.iter().find(|(c, _)| *c == s.corner) else {
                    continue;
                };
                if !key.intersects(query.key_expr()) {
                    continue;
                }
                if let Err(e) = query.reply(key.clone(), q_shared.state_json(&s)).await {
                    tracing::warn!("zenoh: replying to a query: {e}");
                }
            }
        }
    });
    tracing::info!(
        mode = %shared.config.zenoh.mode,
        listen = ?shared.config.zenoh.listen,
        connect = ?shared.config.zenoh.connect,
        "zenoh session open"
    );
    let publisher = tokio::spawn(publish(session.clone(), shared, vehicle, out));
    Ok(ZenohSide {
        session,
        token,
        queryable,
        publisher,
    })
}

async fn declare(
    session: &Session,
    key: String,
    cc: CongestionControl,
) -> Option<Publisher<'static>> {
    match session
        .declare_publisher(key.clone())
        .congestion_control(cc)
        .await
    {
        Ok(p) => Some(p),
        Err(e) => {
            tracing::error!("zenoh: declaring the publisher on {key}: {e}");
            None
        }
    }
}

async fn publish(
    session: Session,
    shared: Arc<Shared>,
    vehicle: String,
    mut out: mpsc::Receiver<Outgoing>,
) {
    let mut states: BTreeMap<Corner, Publisher<'static>> = BTreeMap::new();
    let mut roads: BTreeMap<Corner, Publisher<'static>> = BTreeMap::new();
    let mut segments: BTreeMap<Corner, Publisher<'static>> = BTreeMap::new();
    let mut car: Option<Publisher<'static>> = None;
    let known = |v: f64| v.is_finite().then_some(v);
    while let Some(o) = out.recv().await {
        let (corner, kind, payload) = match o {
            Outgoing::Vehicle(v) => {
                let payload = encode_vehicle(&VehicleMessage::of_state(
                    &vehicle,
                    &v,
                    monotonic_to_unix_ns(v.t_ns),
                ));
                if car.is_none() {
                    car = declare(&session, vehicle_key(&vehicle), CongestionControl::Block).await;
                }
                if let Some(p) = &car {
                    match p.put(payload).await {
                        Ok(()) => {
                            if let Ok(m) = shared.metrics.lock() {
                                m.on_publication("vehicle");
                            }
                        }
                        Err(e) => tracing::warn!("zenoh: publishing the vehicle state: {e}"),
                    }
                }
                continue;
            }
            Outgoing::State(s) => (s.corner, "state", shared.state_json(&s)),
            Outgoing::Road(p) => (
                p.corner,
                "road",
                encode_road(&RoadMessage {
                    v: WIRE_VERSION,
                    vehicle: vehicle.clone(),
                    corner: p.corner,
                    seq: p.seq,
                    t_s: p.t_s,
                    z_r_m: (p.valid && p.z_r_m.is_finite()).then_some(p.z_r_m),
                }),
            ),
            Outgoing::Segment(corner, seg, place) => (
                corner,
                "segment",
                encode_segment(&SegmentMessage {
                    v: WIRE_VERSION,
                    vehicle: vehicle.clone(),
                    corner,
                    start_m: seg.start_m,
                    end_m: seg.end_m,
                    t_start_s: seg.t_start_s,
                    t_end_s: seg.t_end_s,
                    class: seg.class.map(roadprof_service::wire::wire_class),
                    gd_n0_m3: known(seg.gd_n0_m3),
                    waviness: known(seg.waviness),
                    iri_m_per_km: known(seg.iri_m_per_km),
                    events: seg.events,
                    lat_deg: place.mid.map(|p| p.0),
                    lon_deg: place.mid.map(|p| p.1),
                    stamp_ns: unix_now_ns(),
                    start_lat_deg: place.start.map(|p| p.0),
                    start_lon_deg: place.start.map(|p| p.1),
                    end_lat_deg: place.end.map(|p| p.0),
                    end_lon_deg: place.end.map(|p| p.1),
                }),
            ),
        };
        let map = match kind {
            "state" => &mut states,
            "road" => &mut roads,
            _ => &mut segments,
        };
        if let std::collections::btree_map::Entry::Vacant(slot) = map.entry(corner) {
            let (key, cc) = match kind {
                "state" => (state_key(&vehicle, corner), CongestionControl::Block),
                "road" => (road_key(&vehicle, corner), CongestionControl::Drop),
                // A segment is rare and meant for a map: never dropped for a slow link.
                _ => (segment_key(&vehicle, corner), CongestionControl::Block),
            };
            match declare(&session, key, cc).await {
                Some(p) => {
                    slot.insert(p);
                }
                None => continue,
            }
        }
        if let Some(p) = map.get(&corner) {
            match p.put(payload).await {
                Ok(()) => {
                    if let Ok(m) = shared.metrics.lock() {
                        m.on_publication(kind);
                    }
                }
                Err(e) => tracing::warn!("zenoh: publishing {kind} of {}: {e}", corner.name()),
            }
        }
    }
}

impl ZenohSide {
    /// Publishes what is left in the channel (its sender must be gone), then withdraws the
    /// token and closes the session, so subscribers see the gateway leave at once.
    pub async fn stop(self) {
        let _ = self.publisher.await;
        if let Err(e) = self.token.undeclare().await {
            tracing::warn!("zenoh: undeclaring the liveliness token: {e}");
        }
        if let Err(e) = self.session.close().await {
            tracing::warn!("zenoh: closing the session: {e}");
        }
        let _ = self.queryable.await;
    }
}
