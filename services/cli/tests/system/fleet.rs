//! `roadprof fleet` through a real `roadprof router` process into a real Zenoh subscriber: 5
//! vehicles for 20 s publish under their own ids, every message decodes, counts match what the
//! fleet reports, positions lie on the network, and the truth file is written.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::{BTreeMap, BTreeSet};
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

use roadprof_proto::zenoh::decode_segment;
use zenoh::Wait;

use crate::common;
use common::{free_port, roadprof, scratch, unique};

/// A child whose stdout lines (and stderr, merged in order of arrival) are collected.
struct Out {
    child: Child,
    lines: Receiver<String>,
    log: Vec<String>,
}

impl Out {
    fn start(args: &[String]) -> Out {
        let mut child = Command::new(roadprof())
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let (tx, rx) = channel();
        let out = child.stdout.take().unwrap();
        let err = child.stderr.take().unwrap();
        let tx2 = tx.clone();
        std::thread::spawn(move || {
            for l in BufReader::new(out).lines().map_while(Result::ok) {
                let _ = tx.send(l);
            }
        });
        std::thread::spawn(move || {
            for l in BufReader::new(err).lines().map_while(Result::ok) {
                let _ = tx2.send(l);
            }
        });
        Out {
            child,
            lines: rx,
            log: Vec::new(),
        }
    }

    fn wait_line(&mut self, needle: &str, timeout: Duration) -> String {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(l) = self.log.iter().find(|l| l.contains(needle)) {
                return l.clone();
            }
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(l) => self.log.push(l),
                Err(_) => panic!("no line with {needle:?}; log:\n{}", self.log.join("\n")),
            }
        }
    }

    fn wait_exit(&mut self, timeout: Duration) -> Option<i32> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                while let Ok(l) = self.lines.recv_timeout(Duration::from_millis(300)) {
                    self.log.push(l);
                }
                return s.code();
            }
            assert!(
                Instant::now() < deadline,
                "no exit; log:\n{}",
                self.log.join("\n")
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Out {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

#[test]
fn five_vehicles_publish_their_segments_through_a_router() {
    let id = unique("fleet");
    let dir = scratch(&id);
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut router = Out::start(&["router".into(), "--listen".into(), endpoint.clone()]);
    router.wait_line("listening on", Duration::from_secs(30));

    let link = roadprof_map::link::Link {
        mode: "client".into(),
        listen: vec![],
        connect: vec![endpoint.clone()],
    };
    let session = zenoh::open(link.config(None).unwrap()).wait().unwrap();
    let sub = session
        .declare_subscriber(roadprof_proto::zenoh::ALL_SEGMENTS_KEY)
        .wait()
        .unwrap();
    let prefix = format!("{id}v");
    let truth = dir.join("truth.json");
    let mut fleet = Out::start(&[
        "fleet".into(),
        "--vehicles".into(),
        "5".into(),
        "--duration".into(),
        "20".into(),
        "--seed".into(),
        "3".into(),
        "--id-prefix".into(),
        prefix.clone(),
        "--truth".into(),
        truth.display().to_string(),
        "--progress".into(),
        "5".into(),
        "--connect".into(),
        endpoint.clone(),
    ]);
    assert_eq!(
        fleet.wait_exit(Duration::from_secs(90)),
        Some(0),
        "{}",
        fleet.log.join("\n")
    );
    let total = fleet.wait_line("fleet: 5 vehicles", Duration::from_secs(1));
    eprintln!("{total}");

    let network = roadprof_fleet::Network::generate(&roadprof_fleet::NetworkSpec {
        seed: 3,
        ..roadprof_fleet::NetworkSpec::default()
    })
    .unwrap();
    let ids: BTreeSet<String> = (1..=5).map(|k| format!("{prefix}{k:04}")).collect();
    let mut per_vehicle: BTreeMap<String, u64> = BTreeMap::new();
    let mut corners: BTreeMap<String, BTreeSet<&'static str>> = BTreeMap::new();
    while let Ok(Some(s)) = sub.recv_timeout(Duration::from_secs(3)) {
        let m = decode_segment(&s.payload().to_bytes()).unwrap();
        assert!(ids.contains(&m.vehicle), "unknown vehicle {}", m.vehicle);
        assert_eq!(
            s.key_expr().as_str(),
            roadprof_proto::zenoh::segment_key(&m.vehicle, m.corner)
        );
        assert!(m.stamp_ns > 0);
        assert!((m.end_m - m.start_m - 100.0).abs() < 1e-6);
        assert!(m.class.is_some() && m.iri_m_per_km.is_some() && m.gd_n0_m3.is_some());
        for p in [
            (m.lat_deg.unwrap(), m.lon_deg.unwrap()),
            (m.start_lat_deg.unwrap(), m.start_lon_deg.unwrap()),
            (m.end_lat_deg.unwrap(), m.end_lon_deg.unwrap()),
        ] {
            let d = network.distance_to_road_m(p);
            assert!(d < 12.0, "{} at {p:?} is {d} m off the network", m.vehicle);
        }
        *per_vehicle.entry(m.vehicle.clone()).or_default() += 1;
        corners
            .entry(m.vehicle.clone())
            .or_default()
            .insert(m.corner.name());
    }
    // 20 s at 40–60 km/h is 220–330 m: two or three segments of four corners each.
    for v in &ids {
        let line = fleet.wait_line(&format!("vehicle {v}:"), Duration::from_secs(1));
        let published: u64 = line
            .split(", ")
            .find(|p| p.ends_with("messages published"))
            .and_then(|p| p.split_whitespace().next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("no count in {line:?}"));
        let got = per_vehicle.get(v).copied().unwrap_or(0);
        assert_eq!(got, published, "{v}: received {got}, fleet says {line:?}");
        assert!((8..=16).contains(&got), "{v}: {got} messages");
        assert_eq!(corners[v].len(), 4);
    }
    let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(&truth).unwrap()).unwrap();
    let features = doc["features"].as_array().unwrap();
    let roads = features
        .iter()
        .filter(|f| f["properties"]["kind"] == "road")
        .count();
    assert_eq!(roads, network.roads.len());
    assert!(features.len() > roads + 300);
    std::fs::remove_dir_all(&dir).unwrap();
}
