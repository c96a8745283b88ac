//! The deployment path over real processes: a `roadprof router` (the Zenoh library in router
//! mode, its own process) with the configuration `roadprof zenoh-config router` writes (TLS
//! only, client certificates required, access control), and Zenoh client sessions in this
//! process, each with its own certificate made here (rcgen) by a CA made here.
//!
//! What must hold: a vehicle's segments reach the map and the dashboards; what the access
//! control denies (a vehicle putting under another vehicle's id, a dashboard putting, a
//! vehicle subscribing to another vehicle or posing as the map) is not delivered, while an
//! allowed message sent after it is (so no test passes by a dead link); a client without a
//! certificate, or with one from another CA, gets no session at all; and a `roadprof map`
//! process behind the same router counts a vehicle's segments (not the forged ones) and answers
//! a dashboard's tile query.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use crate::common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};
use zenoh::Wait;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;

use common::{Proc, eventually, free_port, map_stats, northbound_segment, roadprof, unique};
use roadprof_proto::WireClass;
use roadprof_proto::zenoh::{decode_tile, encode_segment};

/// How long a denied message is given to arrive anyway before its absence counts.
const GRACE: Duration = Duration::from_millis(600);
/// How long an allowed message may take.
const DELIVERY: Duration = Duration::from_secs(10);

/// A scratch directory under Cargo's per-test temporary directory (inside the target dir).
fn scratch(tag: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(unique(tag));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A certificate authority made for one test.
struct Ca {
    issuer: Issuer<'static, KeyPair>,
    pem: PathBuf,
    dir: PathBuf,
}

impl Ca {
    fn new(dir: &Path, name: &str) -> Ca {
        let mut p = CertificateParams::new(Vec::<String>::new()).unwrap();
        p.distinguished_name.push(DnType::CommonName, name);
        p.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        p.key_usages = vec![
            KeyUsagePurpose::KeyCertSign,
            KeyUsagePurpose::CrlSign,
            KeyUsagePurpose::DigitalSignature,
        ];
        let key = KeyPair::generate().unwrap();
        let cert = p.self_signed(&key).unwrap();
        let pem = dir.join(format!("{name}.pem"));
        std::fs::write(&pem, cert.pem()).unwrap();
        Ca {
            issuer: Issuer::new(p, key),
            pem,
            dir: dir.to_path_buf(),
        }
    }

    /// A certificate with common name `cn` (valid for localhost and 127.0.0.1, server and
    /// client use), written as `<stem>.pem` and `<stem>.key`.
    fn issue(&self, cn: &str, stem: &str) -> (PathBuf, PathBuf) {
        let mut p = CertificateParams::new(vec!["localhost".into(), "127.0.0.1".into()]).unwrap();
        p.distinguished_name.push(DnType::CommonName, cn);
        p.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        p.extended_key_usages = vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ];
        let key = KeyPair::generate().unwrap();
        let cert = p.signed_by(&key, &self.issuer).unwrap();
        let (c, k) = (
            self.dir.join(format!("{stem}.pem")),
            self.dir.join(format!("{stem}.key")),
        );
        std::fs::write(&c, cert.pem()).unwrap();
        std::fs::write(&k, key.serialize_pem()).unwrap();
        (c, k)
    }
}

/// Runs `roadprof args` to completion and asserts success.
fn run(args: &[&str]) {
    let out = Command::new(roadprof()).args(args).output().unwrap();
    assert!(
        out.status.success(),
        "roadprof {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A test deployment: the fleet CA, a router listening on TLS, and client configurations.
struct Deployment {
    ca: Ca,
    dir: PathBuf,
    endpoint: String,
    _router: Proc,
}

impl Deployment {
    /// Makes the CA and the router's certificate, writes the router's configuration with
    /// `roadprof zenoh-config router` and starts `roadprof router` on it.
    fn start(tag: &str) -> Deployment {
        Deployment::start_with(tag, &["v0001", "v0002"])
    }

    /// The same for the fleet `vehicles`.
    fn start_with(tag: &str, vehicles: &[&str]) -> Deployment {
        let dir = scratch(tag);
        let ca = Ca::new(&dir, "fleet-ca");
        let (cert, key) = ca.issue("router-1", "router");
        let endpoint = format!("tls/127.0.0.1:{}", free_port());
        let list = dir.join("vehicles.txt");
        std::fs::write(&list, format!("# the fleet\n{}\n", vehicles.join("\n"))).unwrap();
        let config = dir.join("router.json5");
        run(&[
            "zenoh-config",
            "router",
            "--listen",
            &endpoint,
            "--ca",
            s(&ca.pem),
            "--cert",
            s(&cert),
            "--key",
            s(&key),
            "--vehicles",
            s(&list),
            "--map-cn",
            "map",
            "--dashboard-cn",
            "dashboard",
            "--out",
            s(&config),
        ]);
        let mut router = Proc::start(
            roadprof(),
            &["router".into(), "--zenoh-config".into(), s(&config).into()],
        );
        let line = router.wait_line("listening on", DELIVERY);
        assert!(line.contains(&endpoint), "{line}");
        Deployment {
            ca,
            dir,
            endpoint,
            _router: router,
        }
    }

    /// A client session of `role` whose certificate has common name `cn`.
    fn client(&self, role: &str, cn: &str) -> zenoh::Session {
        let c = zenoh::Config::from_file(self.client_config(role, cn)).unwrap();
        zenoh::open(c)
            .wait()
            .unwrap_or_else(|e| panic!("{cn} could not open a session: {e}"))
    }

    /// The configuration of a client of `role` with a new certificate of common name `cn`,
    /// written by `roadprof zenoh-config client`.
    fn client_config(&self, role: &str, cn: &str) -> PathBuf {
        let (cert, key) = self.ca.issue(cn, &format!("client-{cn}"));
        let config = self.dir.join(format!("client-{cn}.json5"));
        run(&[
            "zenoh-config",
            "client",
            "--role",
            role,
            "--connect",
            &self.endpoint,
            "--ca",
            s(&self.ca.pem),
            "--cert",
            s(&cert),
            "--key",
            s(&key),
            "--out",
            s(&config),
        ]);
        config
    }
}

type Sub = Subscriber<FifoChannelHandler<Sample>>;

/// `key=payload` of a sample.
fn text(sample: &Sample) -> String {
    format!(
        "{}={}",
        sample.key_expr(),
        sample.payload().try_to_string().unwrap()
    )
}

/// How often an allowed message is sent again while it has not arrived: a put can be lost
/// while a link of a loaded machine is re-established, and delivery, not a single put, is what
/// the access control must not prevent.
const RESEND: Duration = Duration::from_millis(500);

/// Sends with `send` (again every [`RESEND`]) until every subscriber of `subs` has received
/// `want` (`key=payload`); returns, per subscriber, everything it received up to it and then
/// for [`GRACE`] longer (so a denied message sent before the first `send`, possibly routed
/// later, would be seen too).
fn deliver(send: &dyn Fn(), subs: &[&Sub], want: &str) -> Vec<Vec<String>> {
    let deadline = Instant::now() + DELIVERY;
    let mut got = vec![Vec::new(); subs.len()];
    let mut arrived = vec![false; subs.len()];
    while !arrived.iter().all(|&a| a) {
        assert!(
            Instant::now() < deadline,
            "{want} did not arrive within {DELIVERY:?}; got {got:?}"
        );
        send();
        let resend_at = Instant::now() + RESEND;
        for (i, sub) in subs.iter().enumerate() {
            while !arrived[i] {
                match sub.recv_timeout(resend_at.saturating_duration_since(Instant::now())) {
                    Ok(Some(sample)) => {
                        let t = text(&sample);
                        arrived[i] = t == want;
                        got[i].push(t);
                    }
                    _ => break,
                }
            }
        }
    }
    let grace_end = Instant::now() + GRACE;
    for (i, sub) in subs.iter().enumerate() {
        while let Ok(Some(sample)) =
            sub.recv_timeout(grace_end.saturating_duration_since(Instant::now()))
        {
            got[i].push(text(&sample));
        }
    }
    got
}

/// Payloads of the replies to `get key` from `session`.
fn replies(session: &zenoh::Session, key: &str) -> Vec<String> {
    let replies = session
        .get(key)
        .timeout(Duration::from_secs(3))
        .wait()
        .unwrap();
    let mut got = Vec::new();
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            got.push(text(sample));
        }
    }
    got.sort();
    got
}

#[test]
fn vehicles_put_only_under_their_own_id_and_dashboards_only_read() {
    let d = Deployment::start("acl");
    let dashboard = d.client("dashboard", "dashboard");
    let map = d.client("map", "map");
    let v1 = d.client("vehicle", "v0001");
    let v2 = d.client("vehicle", "v0002");

    let watch = dashboard.declare_subscriber("roadprof/**").wait().unwrap();
    let segments = map
        .declare_subscriber("roadprof/*/*/segment")
        .wait()
        .unwrap();
    let _tiles = map
        .declare_queryable("roadprof/map/**")
        .callback(|q| {
            q.reply("roadprof/map/r1/t1", "tile").wait().unwrap();
        })
        .wait()
        .unwrap();

    // Allowed: v0001 under its own id, through a declared publisher as the gateway does (it
    // sends only where the router told it a subscriber is: the interest rule).
    let key1 = "roadprof/v0001/FL/segment";
    deliver(
        &|| v1.put(key1, "warm-up").wait().unwrap(),
        &[&segments],
        &format!("{key1}=warm-up"),
    );
    // Blocking, not dropping, under congestion, as the gateway declares its segments'.
    let publisher = v1
        .declare_publisher(key1)
        .congestion_control(CongestionControl::Block)
        .wait()
        .unwrap();
    // A new publisher sends only once the router's interest has reached it.
    deliver(
        &|| publisher.put("warm-up publisher").wait().unwrap(),
        &[&segments],
        &format!("{key1}=warm-up publisher"),
    );
    let s1 = format!("{key1}=s1");
    for seen in deliver(
        &|| publisher.put("s1").wait().unwrap(),
        &[&segments, &watch],
        &s1,
    ) {
        assert!(seen.contains(&s1), "{seen:?}");
    }

    // Denied: v0001 putting under v0002's id; the allowed put after it arrives.
    let key2 = "roadprof/v0002/FL/segment";
    v1.put(key2, "forged").wait().unwrap();
    for got in deliver(
        &|| publisher.put("s2").wait().unwrap(),
        &[&segments, &watch],
        &format!("{key1}=s2"),
    ) {
        assert!(
            !got.iter().any(|m| m.contains("forged")),
            "a vehicle put under another id: {got:?}"
        );
    }

    // Denied: a dashboard putting (a plain put always goes to the router); v0001's after it
    // arrives at the map.
    dashboard.put(key1, "from-dashboard").wait().unwrap();
    let got = deliver(
        &|| publisher.put("s3").wait().unwrap(),
        &[&segments],
        &format!("{key1}=s3"),
    )
    .concat();
    assert!(
        !got.iter().any(|m| m.contains("from-dashboard")),
        "a dashboard put: {got:?}"
    );

    // Denied: v0001 subscribing to v0002, and declaring a queryable in the map's space; then
    // v0001's own queryable (allowed, declared after both) shows the declarations got through.
    let eavesdrop = v1.declare_subscriber("roadprof/v0002/**").wait().unwrap();
    let _fake_map = v1
        .declare_queryable("roadprof/map/**")
        .callback(|q| {
            q.reply("roadprof/map/r1/t1", "fake").wait().unwrap();
        })
        .wait()
        .unwrap();
    let _own = v1
        .declare_queryable("roadprof/v0001/**")
        .callback(|q| {
            q.reply("roadprof/v0001/FL/state", "own").wait().unwrap();
        })
        .wait()
        .unwrap();
    let deadline = Instant::now() + DELIVERY;
    while replies(&dashboard, "roadprof/v0001/**").is_empty() {
        assert!(
            Instant::now() < deadline,
            "v0001's own queryable never answered"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    assert_eq!(
        replies(&dashboard, "roadprof/v0001/**"),
        ["roadprof/v0001/FL/state=own"]
    );
    assert_eq!(
        replies(&dashboard, "roadprof/map/**"),
        ["roadprof/map/r1/t1=tile"],
        "only the map answers in the map's space"
    );
    // v0002's segment reaches the map and the dashboard, not v0001.
    deliver(
        &|| v2.put(key2, "v2-own").wait().unwrap(),
        &[&segments, &watch],
        &format!("{key2}=v2-own"),
    );
    assert!(
        eavesdrop.try_recv().ok().flatten().is_none(),
        "a vehicle heard another vehicle"
    );

    for session in [dashboard, map, v1, v2] {
        session.close().wait().unwrap();
    }
}

#[test]
fn strangers_get_no_session() {
    let d = Deployment::start("mtls");
    // A client without a certificate: the router (mTLS) refuses the link.
    let bare = d.dir.join("bare.json5");
    std::fs::write(
        &bare,
        serde_json::json!({
            "mode": "client",
            "connect": { "endpoints": [d.endpoint] },
            "scouting": { "multicast": { "enabled": false } },
            "transport": { "link": { "tls": { "root_ca_certificate": s(&d.ca.pem) } } },
        })
        .to_string(),
    )
    .unwrap();
    let c = zenoh::Config::from_file(&bare).unwrap();
    assert!(
        zenoh::open(c).wait().is_err(),
        "a client without a certificate got a session"
    );

    // A certificate from another CA with a known common name: refused too.
    let other = Ca::new(&d.dir, "other-ca");
    let (cert, key) = other.issue("dashboard", "impostor");
    let impostor = d.dir.join("impostor.json5");
    run(&[
        "zenoh-config",
        "client",
        "--role",
        "dashboard",
        "--connect",
        &d.endpoint,
        "--ca",
        s(&d.ca.pem),
        "--cert",
        s(&cert),
        "--key",
        s(&key),
        "--out",
        s(&impostor),
    ]);
    let c = zenoh::Config::from_file(&impostor).unwrap();
    assert!(
        zenoh::open(c).wait().is_err(),
        "a certificate from another CA got a session"
    );

    // The fleet CA's dashboard certificate does get one (the router was up all along).
    d.client("dashboard", "dashboard").close().wait().unwrap();
}

/// A 100 m segment of vehicle `vehicle` heading north from a point in Grenoble.
fn segment(vehicle: &str, k: usize) -> String {
    let lat = 45.1885 + k as f64 * 0.0009;
    encode_segment(&northbound_segment(
        vehicle,
        k,
        lat,
        5.7245,
        WireClass::C,
        4.0,
    ))
}

/// A `roadprof map` behind the deployment's router, with the map's certificate.
fn start_map(d: &Deployment) -> (Proc, u16) {
    let config = d.client_config("map", "map");
    let hport = free_port();
    let mut map = Proc::start(
        roadprof(),
        &[
            "map".into(),
            "--zenoh-config".into(),
            // No --mode: the map takes the file's (client).
            s(&config).into(),
            "--http".into(),
            format!("127.0.0.1:{hport}"),
            "--store".into(),
            s(&d.dir.join("store")).into(),
            "--batch-ms".into(),
            "5".into(),
        ],
    );
    map.wait_line("map listening on", DELIVERY);
    (map, hport)
}

/// The map's `segments` count.
fn map_segments(port: u16) -> u64 {
    map_stats(port)["segments"].as_u64().unwrap()
}

#[test]
fn vehicles_reach_the_map_over_mutual_tls() {
    let d = Deployment::start("tlsmap");
    let (_map, hport) = start_map(&d);
    let v1 = d.client("vehicle", "v0001");
    let dashboard = d.client("dashboard", "dashboard");
    // The map's subscription reaches the router: v0001's segments are counted.
    let key1 = "roadprof/v0001/FL/segment";
    let mut k = 0;
    eventually("v0001's first segment on the map", DELIVERY, || {
        v1.put(key1, segment("v0001", k)).wait().unwrap();
        k += 1;
        std::thread::sleep(Duration::from_millis(200));
        (map_segments(hport) > 0).then_some(())
    });
    let before = map_segments(hport);
    // v0001 forging v0002's segment is denied; its own next one is counted.
    // Blocking puts, as the gateway's segments: this one is counted, so it must not be dropped.
    v1.put("roadprof/v0002/FL/segment", segment("v0002", 0))
        .congestion_control(CongestionControl::Block)
        .wait()
        .unwrap();
    v1.put(key1, segment("v0001", k))
        .congestion_control(CongestionControl::Block)
        .wait()
        .unwrap();
    eventually("v0001's next segment on the map", DELIVERY, || {
        (map_segments(hport) > before).then_some(())
    });
    std::thread::sleep(GRACE);
    assert_eq!(
        map_segments(hport),
        before + 1,
        "the forged segment counted"
    );
    // A dashboard reads the map's tiles over Zenoh.
    let tiles = dashboard
        .get("roadprof/map/**")
        .timeout(Duration::from_secs(5))
        .wait()
        .unwrap();
    let mut n = 0;
    while let Ok(reply) = tiles.recv() {
        let sample = reply.result().expect("a tile");
        decode_tile(&sample.payload().to_bytes()).unwrap();
        n += 1;
    }
    assert!(n > 0, "no tile answered");
    for session in [v1, dashboard] {
        session.close().wait().unwrap();
    }
}

/// The whole deployment path with real processes only: `roadprof fleet` (each vehicle its own
/// session with its own certificate) → `roadprof router` (mutual TLS, access control) →
/// `roadprof map`; every published segment counted, none dropped.
#[test]
fn the_fleet_reaches_the_map_over_mutual_tls() {
    let ids = ["v0001", "v0002", "v0003"];
    let d = Deployment::start_with("tlsfleet", &ids);
    let (_map, hport) = start_map(&d);
    // `--vehicle-certs DIR`: DIR/<id>/cert.pem and key.pem, one per vehicle.
    let certs = d.dir.join("vehicle-certs");
    for id in ids {
        std::fs::create_dir_all(certs.join(id)).unwrap();
        let (cert, key) = d.ca.issue(id, &format!("vehicle-certs/{id}/cert"));
        std::fs::rename(key, certs.join(id).join("key.pem")).unwrap();
        assert!(cert.ends_with("cert.pem"));
    }
    // The vehicles' shared configuration (CA, TLS endpoint); each gets its own certificate.
    let base = d.client_config("vehicle", "v0001");
    // A fixed-length run (16 s of driving): its summary goes to standard output.
    let out = Command::new(roadprof())
        .args([
            "fleet",
            "--vehicles",
            "3",
            "--duration",
            "16",
            "--seed",
            "5",
            "--zenoh-config",
            s(&base),
            "--vehicle-certs",
            s(&certs),
            "--connect",
            &d.endpoint,
            "--progress",
            "0",
        ])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let total = stdout
        .lines()
        .find(|l| l.starts_with("fleet: 3 vehicles"))
        .unwrap_or_else(|| panic!("no fleet summary in {stdout}"));
    let published: u64 = total
        .split(", ")
        .find(|p| p.ends_with("messages published"))
        .and_then(|p| p.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no message count in {total:?}"));
    assert!(total.contains(", 0 failed"), "{total}");
    assert!(published >= 12, "{total}");
    let s = eventually("every published segment counted", DELIVERY, || {
        let s = map_stats(hport);
        (s["segments"].as_u64() == Some(published)).then_some(s)
    });
    let dropped = common::dropped_total(&s);
    assert_eq!(dropped, 0, "{s}");
}
