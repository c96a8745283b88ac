//! The deployment path over real processes: a `roadprof router` (the Zenoh library in router
//! mode, its own process) with the configuration `roadprof zenoh-config router` writes (TLS
//! only, client certificates required, access control), and Zenoh client sessions in this
//! process, each with its own certificate made here (rcgen) by a CA made here.
//!
//! What must hold: a vehicle's segments reach the map and the dashboards; what the access
//! control denies (a vehicle putting under another vehicle's id, a dashboard putting, a
//! vehicle subscribing to another vehicle or posing as the map) is not delivered, while an
//! allowed message sent after it is (so no test passes by a dead link); a client without a
//! certificate, or with one from another CA, gets no session at all.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};
use zenoh::Wait;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;

use common::{roadprof, unique};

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

/// A port free right now on 127.0.0.1.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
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

/// A running `roadprof router`; killed when dropped.
struct Router {
    child: Child,
    _stdout: Receiver<String>,
}

impl Drop for Router {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A test deployment: the fleet CA, a router listening on TLS, and client configurations.
struct Deployment {
    ca: Ca,
    dir: PathBuf,
    endpoint: String,
    _router: Router,
}

impl Deployment {
    /// Makes the CA and the router's certificate, writes the router's configuration with
    /// `roadprof zenoh-config router` and starts `roadprof router` on it.
    fn start(tag: &str) -> Deployment {
        let dir = scratch(tag);
        let ca = Ca::new(&dir, "fleet-ca");
        let (cert, key) = ca.issue("router-1", "router");
        let endpoint = format!("tls/127.0.0.1:{}", free_port());
        let vehicles = dir.join("vehicles.txt");
        std::fs::write(&vehicles, "# the fleet\nv0001\nv0002\n").unwrap();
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
            s(&vehicles),
            "--map-cn",
            "map",
            "--dashboard-cn",
            "dashboard",
            "--out",
            s(&config),
        ]);
        let mut child = Command::new(roadprof())
            .args(["router", "--zenoh-config", s(&config)])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let out = child.stdout.take().unwrap();
        let (tx, rx) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let router = Router { child, _stdout: rx };
        let line = router
            ._stdout
            .recv_timeout(DELIVERY)
            .expect("roadprof router did not say it listens");
        assert!(line.contains("listening on"), "{line}");
        assert!(line.contains(&endpoint), "{line}");
        Deployment {
            ca,
            dir,
            endpoint,
            _router: router,
        }
    }

    /// A client session of `role` whose certificate has common name `cn`, its configuration
    /// written by `roadprof zenoh-config client`.
    fn client(&self, role: &str, cn: &str) -> zenoh::Session {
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
        let c = zenoh::Config::from_file(&config).unwrap();
        zenoh::open(c)
            .wait()
            .unwrap_or_else(|e| panic!("{cn} could not open a session: {e}"))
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

/// Receives on `sub` until `want` (`key=payload`) arrives; returns everything received up to
/// it, and then for [`GRACE`] longer (so a message sent before `want` on another session,
/// possibly routed later, would be seen too).
fn receive_until(sub: &Sub, want: &str) -> Vec<String> {
    let deadline = Instant::now() + DELIVERY;
    let mut got = Vec::new();
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match sub.recv_timeout(left) {
            Ok(Some(sample)) => {
                let t = text(&sample);
                let hit = t == want;
                got.push(t);
                if hit {
                    break;
                }
            }
            _ => panic!("{want} did not arrive within {DELIVERY:?}; got {got:?}"),
        }
    }
    let grace_end = Instant::now() + GRACE;
    while let Ok(Some(sample)) =
        sub.recv_timeout(grace_end.saturating_duration_since(Instant::now()))
    {
        got.push(text(&sample));
    }
    got
}

/// Puts `payload` on `key` from `session` every 100 ms until `sub` receives it (declarations
/// take a moment to reach the router).
fn put_until_received(session: &zenoh::Session, key: &str, payload: &str, sub: &Sub) {
    let want = format!("{key}={payload}");
    let deadline = Instant::now() + DELIVERY;
    while Instant::now() < deadline {
        session.put(key, payload).wait().unwrap();
        if let Ok(Some(sample)) = sub.recv_timeout(Duration::from_millis(100))
            && text(&sample) == want
        {
            while sub.try_recv().ok().flatten().is_some() {}
            return;
        }
    }
    panic!("{want} never arrived");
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
    put_until_received(&v1, key1, "warm-up", &segments);
    let publisher = v1.declare_publisher(key1).wait().unwrap();
    publisher.put("s1").wait().unwrap();
    assert!(receive_until(&segments, &format!("{key1}=s1")).contains(&format!("{key1}=s1")));
    let seen = receive_until(&watch, &format!("{key1}=s1"));
    assert!(seen.contains(&format!("{key1}=s1")), "{seen:?}");

    // Denied: v0001 putting under v0002's id; the allowed put after it arrives.
    let key2 = "roadprof/v0002/FL/segment";
    v1.put(key2, "forged").wait().unwrap();
    publisher.put("s2").wait().unwrap();
    for got in [
        receive_until(&segments, &format!("{key1}=s2")),
        receive_until(&watch, &format!("{key1}=s2")),
    ] {
        assert!(
            !got.iter().any(|m| m.contains("forged")),
            "a vehicle put under another id: {got:?}"
        );
    }

    // Denied: a dashboard putting (a plain put always goes to the router); v0001's after it
    // arrives at the map.
    dashboard.put(key1, "from-dashboard").wait().unwrap();
    publisher.put("s3").wait().unwrap();
    let got = receive_until(&segments, &format!("{key1}=s3"));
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
    v2.put(key2, "v2-own").wait().unwrap();
    receive_until(&segments, &format!("{key2}=v2-own"));
    receive_until(&watch, &format!("{key2}=v2-own"));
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
