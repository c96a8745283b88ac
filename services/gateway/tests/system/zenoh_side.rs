//! The gateway's Zenoh side with a real Rust Zenoh client over tcp loopback: publications, the
//! queryable, and the liveliness token across a stop and a restart. Unique ports per test,
//! scouting off, every wait bounded.

#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::field_reassign_with_default
)]

use std::future::IntoFuture;
use std::time::Duration;

use roadprof_estimator::iso8608::IsoClass;
use roadprof_gateway::model::{Corner, Input, RoadPoint};
use roadprof_gateway::testing::{default_effective, settings_responder, state};
use roadprof_gateway::{Gateway, GatewayConfig};
use roadprof_proto::WireClass;
use roadprof_proto::zenoh::{decode_road, decode_state};
use tokio::sync::mpsc;
use zenoh::sample::SampleKind;

fn free_port() -> u16 {
    roadprof_gateway::testing::free_loopback_port().unwrap()
}

const WAIT: Duration = Duration::from_secs(20);

async fn within<T>(what: &str, f: impl IntoFuture<Output = T>) -> T {
    tokio::time::timeout(WAIT, f.into_future())
        .await
        .unwrap_or_else(|_| panic!("timed out waiting for {what}"))
}

fn config(zenoh_port: u16) -> GatewayConfig {
    let mut c = GatewayConfig::default();
    c.http.listen = "127.0.0.1:0".parse().unwrap();
    c.zenoh.listen = vec![format!("tcp/127.0.0.1:{zenoh_port}")];
    c
}

async fn start(vehicle: &str, c: GatewayConfig) -> (Gateway, mpsc::Sender<Input>) {
    let (tx, rx) = mpsc::channel(1024);
    let g = within(
        "gateway start",
        Gateway::start(vehicle, c, rx, settings_responder(default_effective())),
    )
    .await
    .unwrap();
    (g, tx)
}

async fn client(zenoh_port: u16) -> zenoh::Session {
    let json = serde_json::json!({
        "mode": "peer",
        "listen": { "endpoints": [] },
        "connect": { "endpoints": [format!("tcp/127.0.0.1:{zenoh_port}")] },
        "scouting": { "multicast": { "enabled": false }, "gossip": { "enabled": false } },
    });
    let c = zenoh::Config::from_json5(&json.to_string()).unwrap();
    within("client session", zenoh::open(c)).await.unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn subscriber_gets_class_changes_and_query_gets_latest() {
    let port = free_port();
    let (gateway, inputs) = start("zt-pub", config(port)).await;
    let session = client(port).await;
    let sub = within(
        "subscriber",
        session.declare_subscriber("roadprof/zt-pub/*/state"),
    )
    .await
    .unwrap();
    // The subscription must have reached the gateway before we publish: feed a first state and
    // wait until it arrives (states repeat at 10 Hz until then).
    let mut seq = 0;
    let first = within("first state", async {
        loop {
            seq += 1;
            inputs
                .send(Input::State(state(Corner::FL, seq, Some(IsoClass::B))))
                .await
                .unwrap();
            if let Ok(Ok(s)) =
                tokio::time::timeout(Duration::from_millis(200), sub.recv_async()).await
            {
                break s;
            }
        }
    })
    .await;
    assert_eq!(first.key_expr().as_str(), "roadprof/zt-pub/FL/state");
    let m = decode_state(&first.payload().to_bytes()).unwrap();
    assert_eq!(
        (m.vehicle.as_str(), m.corner, m.class),
        ("zt-pub", Corner::FL, Some(WireClass::B))
    );

    // A class change on another corner is published at once, and received.
    inputs
        .send(Input::State(state(Corner::RR, 500, Some(IsoClass::D))))
        .await
        .unwrap();
    let got = within("RR state", async {
        loop {
            let s = sub.recv_async().await.unwrap();
            let m = decode_state(&s.payload().to_bytes()).unwrap();
            if m.corner == Corner::RR {
                break m;
            }
        }
    })
    .await;
    assert_eq!((got.seq, got.class), (500, Some(WireClass::D)));

    // The queryable answers each corner's latest state, filtered by the selector.
    inputs
        .send(Input::State(state(Corner::RR, 501, Some(IsoClass::D))))
        .await
        .unwrap();
    let latest = within("latest state in the hub", async {
        loop {
            let replies = session.get("roadprof/zt-pub/**").await.unwrap();
            let mut got = Vec::new();
            while let Ok(r) = replies.recv_async().await {
                let s = r.result().unwrap();
                got.push((
                    s.key_expr().to_string(),
                    decode_state(&s.payload().to_bytes()).unwrap(),
                ));
            }
            got.sort_by_key(|(k, _)| k.clone());
            if got.iter().any(|(_, m)| m.seq == 501) {
                break got;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await;
    let keys: Vec<&str> = latest.iter().map(|(k, _)| k.as_str()).collect();
    assert_eq!(
        keys,
        ["roadprof/zt-pub/FL/state", "roadprof/zt-pub/RR/state"]
    );
    assert_eq!(latest[1].1.class, Some(WireClass::D));
    let replies = within("RR query", session.get("roadprof/zt-pub/RR/state"))
        .await
        .unwrap();
    let mut n = 0;
    while let Ok(r) = within("reply", replies.recv_async()).await {
        let s = r.result().unwrap();
        assert_eq!(s.key_expr().as_str(), "roadprof/zt-pub/RR/state");
        n += 1;
    }
    assert_eq!(n, 1);
    within("close", session.close()).await.unwrap();
    within("stop", gateway.stop()).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn road_estimates_published_when_configured() {
    let port = free_port();
    let mut c = config(port);
    c.zenoh.road_hz = 50.0;
    let (gateway, inputs) = start("zt-road", c).await;
    let session = client(port).await;
    let sub = within(
        "subscriber",
        session.declare_subscriber("roadprof/zt-road/FR/road"),
    )
    .await
    .unwrap();
    let got = within("a road estimate", async {
        let mut seq = 0u64;
        loop {
            // 200 Hz of drive time; every 4th is due at 50 Hz.
            for _ in 0..8 {
                seq += 1;
                inputs
                    .send(Input::Road(RoadPoint {
                        corner: Corner::FR,
                        seq,
                        t_s: seq as f64 / 200.0,
                        z_r_m: 0.001,
                        valid: true,
                    }))
                    .await
                    .unwrap();
            }
            if let Ok(Ok(s)) =
                tokio::time::timeout(Duration::from_millis(200), sub.recv_async()).await
            {
                break decode_road(&s.payload().to_bytes()).unwrap();
            }
        }
    })
    .await;
    assert_eq!(got.corner, Corner::FR);
    assert_eq!(got.z_r_m, Some(0.001));
    within("close", session.close()).await.unwrap();
    within("stop", gateway.stop()).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn liveliness_token_follows_the_gateway() {
    let port = free_port();
    let session_port = port;
    let (gateway, _inputs) = start("zt-live", config(port)).await;
    let session = client(session_port).await;
    let live = within(
        "liveliness subscriber",
        session
            .liveliness()
            .declare_subscriber("roadprof/zt-live/gateway")
            .history(true),
    )
    .await
    .unwrap();
    let s = within("token appears", live.recv_async()).await.unwrap();
    assert_eq!(s.kind(), SampleKind::Put);
    assert_eq!(s.key_expr().as_str(), "roadprof/zt-live/gateway");

    within("stop", gateway.stop()).await.unwrap();
    let s = within("token disappears", live.recv_async()).await.unwrap();
    assert_eq!(s.kind(), SampleKind::Delete);
    // A liveliness query finds no gateway now.
    let replies = within(
        "liveliness get",
        session.liveliness().get("roadprof/zt-live/gateway"),
    )
    .await
    .unwrap();
    assert!(within("no reply", replies.recv_async()).await.is_err());

    // Restart on the same port: the client reconnects and sees the token again.
    let (gateway, _inputs) = start("zt-live", config(port)).await;
    let s = within("token returns", live.recv_async()).await.unwrap();
    assert_eq!(s.kind(), SampleKind::Put);
    within("close", session.close()).await.unwrap();
    within("stop", gateway.stop()).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn segments_are_published_as_versioned_json() {
    use roadprof_estimator::classify::RoadSegment;
    use roadprof_proto::zenoh::decode_segment;
    let port = free_port();
    let (gateway, inputs) = start("zt-seg", config(port)).await;
    let session = client(port).await;
    let sub = within(
        "subscriber",
        session.declare_subscriber("roadprof/zt-seg/*/segment"),
    )
    .await
    .unwrap();
    let segment = |index: u64| RoadSegment {
        index,
        start_m: 100.0 * index as f64,
        end_m: 100.0 * (index + 1) as f64,
        t_start_s: 10.0 * index as f64,
        t_end_s: 10.0 * (index + 1) as f64,
        class: Some(IsoClass::C),
        gd_n0_m3: 2.6e-4,
        waviness: 2.0,
        iri_m_per_km: f64::NAN,
        events: 1,
        samples: 2000,
    };
    // Segments are published once each, so keep sending until the subscription has reached
    // the gateway, then check one.
    let got = within("a segment", async {
        let mut index = 0;
        loop {
            inputs
                .send(Input::Segment {
                    corner: Corner::RL,
                    segment: segment(index),
                    place: roadprof_service::wire::SegmentPlace {
                        mid: Some((45.1875, 5.71875)),
                        start: Some((45.1871, 5.71875)),
                        end: Some((45.1879, 5.71875)),
                    },
                })
                .await
                .unwrap();
            index += 1;
            if let Ok(Ok(s)) =
                tokio::time::timeout(Duration::from_millis(200), sub.recv_async()).await
            {
                break s;
            }
        }
    })
    .await;
    assert_eq!(got.key_expr().as_str(), "roadprof/zt-seg/RL/segment");
    let m = decode_segment(&got.payload().to_bytes()).unwrap();
    assert_eq!(m.vehicle, "zt-seg");
    assert_eq!(m.corner, Corner::RL);
    assert_eq!(m.end_m - m.start_m, 100.0);
    assert_eq!(m.class, Some(WireClass::C));
    assert_eq!(m.iri_m_per_km, None, "an unknown IRI goes out as null");
    assert_eq!(m.events, 1);
    assert_eq!((m.lat_deg, m.lon_deg), (Some(45.1875), Some(5.71875)));
    drop(inputs);
    within("gateway stop", gateway.stop()).await.unwrap();
}
