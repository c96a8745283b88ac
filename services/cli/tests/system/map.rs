//! The fleet map with real processes: a `roadprof router`, `roadprof map` instances and a
//! Zenoh session in the test publishing as vehicles would; the map answered over HTTP (a real
//! client) and its Zenoh queryable; bad messages dropped and counted; a SIGKILL survived; a
//! damaged store refused.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::common;
use common::*;
use roadprof_proto::WireClass;
use roadprof_proto::zenoh::{decode_tile, encode_segment};
use zenoh::Wait;

const SHORT: Duration = Duration::from_secs(60);

fn router(port: u16) -> Proc {
    let mut p = Proc::start(
        roadprof(),
        &[
            "router".into(),
            "--listen".into(),
            format!("tcp/127.0.0.1:{port}"),
        ],
    );
    p.wait_line("listening on", SHORT);
    p
}

fn map(router_port: u16, store: &Path, extra: &[&str]) -> (Proc, u16) {
    // Port 0, read back from the map's own line: a port picked free beforehand can be taken by
    // another test's connection before the map binds it.
    let mut args: Vec<String> = vec![
        "map".into(),
        "--mode".into(),
        "client".into(),
        "--connect".into(),
        format!("tcp/127.0.0.1:{router_port}"),
        "--http".into(),
        "127.0.0.1:0".into(),
        "--store".into(),
        store.display().to_string(),
        "--batch-ms".into(),
        "5".into(),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    let mut p = Proc::start(roadprof(), &args);
    let line = p.wait_line("map listening on", SHORT);
    let port = line
        .rsplit(':')
        .next()
        .and_then(|port| port.trim().parse().ok())
        .unwrap_or_else(|| panic!("no port in {line:?}"));
    (p, port)
}

/// A router and a scratch folder for one test, the folder removed when the test is done (the
/// processes declared after it are stopped first).
struct Site {
    id: String,
    dir: PathBuf,
    rport: u16,
    _router: Proc,
}

impl Site {
    fn new(tag: &str) -> Site {
        let id = unique(tag);
        let dir = scratch(&id);
        let rport = free_port();
        let _router = router(rport);
        Site {
            id,
            dir,
            rport,
            _router,
        }
    }
}

impl Drop for Site {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn client(router_port: u16) -> zenoh::Session {
    let config = roadprof_map::link::Link {
        mode: "client".into(),
        listen: vec![],
        connect: vec![format!("tcp/127.0.0.1:{router_port}")],
    }
    .config(None)
    .unwrap();
    zenoh::open(config).wait().unwrap()
}

fn put(session: &zenoh::Session, key: &str, payload: &[u8]) {
    session.put(key, payload.to_vec()).wait().unwrap();
}

fn features(port: u16, query: &str) -> Vec<serde_json::Value> {
    let (status, body) = http(port, "GET", &format!("/api/v1/map{query}"), &[], "");
    assert_eq!(status, 200, "{body}");
    let v = json(&body);
    assert_eq!(v["type"], "FeatureCollection");
    v["features"].as_array().unwrap().clone()
}

const LAT: f64 = 45.1885;
const LON: f64 = 5.7245;

#[test]
fn map_aggregates_vehicles_survives_sigkill_and_drops_bad_messages() {
    let site = Site::new("map");
    let (dir, rport) = (&site.dir, site.rport);
    let store = dir.join("store");
    let (mut m, hport) = map(rport, &store, &["--region", "5.6,45.1,5.9,45.3"]);
    let session = client(rport);
    // The map's subscription reaches the router before the first put.
    std::thread::sleep(Duration::from_millis(500));
    // Three vehicles drive the same 300 m north; one of them reports a D once.
    let mut sent = 0;
    for v in ["veh-a", "veh-b", "veh-c"] {
        for k in 0..3 {
            let class = if v == "veh-c" && k == 1 {
                WireClass::D
            } else {
                WireClass::C
            };
            let iri = if v == "veh-c" && k == 1 { 40.0 } else { 4.0 };
            let lat = LAT + k as f64 * 100.0 / 111_195.0;
            let seg = northbound_segment(v, k, lat, LON, class, iri);
            put(
                &session,
                &format!("roadprof/{v}/FL/segment"),
                encode_segment(&seg).as_bytes(),
            );
            sent += 1;
        }
    }
    // Bad input: each dropped under its reason, the map goes on.
    let good = encode_segment(&northbound_segment("veh-a", 9, LAT, LON, WireClass::C, 4.0));
    let key = "roadprof/veh-a/FL/segment";
    put(&session, key, b"{\"v\":1,");
    put(&session, key, good.replace("\"v\":1", "\"v\":7").as_bytes());
    put(&session, key, &vec![b' '; 9000]);
    put(&session, "roadprof/veh-z/FL/segment", good.as_bytes());
    put(
        &session,
        key,
        good.replace("\"iri_m_per_km\":4.0", "\"iri_m_per_km\":NaN")
            .as_bytes(),
    );
    let paris = encode_segment(&northbound_segment(
        "veh-a",
        10,
        48.85,
        2.35,
        WireClass::C,
        4.0,
    ));
    put(&session, key, paris.as_bytes());
    let s = eventually("every segment counted", SHORT, || {
        let s = map_stats(hport);
        let dropped = dropped_total(&s);
        (s["segments"].as_u64() == Some(sent) && dropped >= 6).then_some(s)
    });
    for reason in [
        "malformed",
        "version",
        "oversized",
        "wrong_vehicle",
        "outside_region",
    ] {
        assert!(s["dropped"][reason].as_u64().unwrap() >= 1, "{reason}: {s}");
    }
    assert_eq!(s["dropped"]["malformed"].as_u64(), Some(2), "{s}");
    assert!(s["delay_ms"]["count"].as_u64().unwrap() >= sent, "{s}");
    assert!(s["delay_ms"]["p99"].as_f64().unwrap() < 10_000.0, "{s}");
    let tiles = features(hport, "");
    assert!(tiles.len() >= 4, "{} tiles", tiles.len());
    // Tiles inside the stretch: every vehicle reported, class C by vote, median IRI 4.
    let inner: Vec<_> = tiles
        .iter()
        .filter(|f| f["properties"]["vehicles"].as_u64() == Some(3))
        .collect();
    assert!(!inner.is_empty(), "{tiles:?}");
    for f in &inner {
        let p = &f["properties"];
        assert_eq!(p["class"], "C", "{p}");
        assert_eq!(p["iri_m_per_km"].as_f64(), Some(4.0), "{p}");
        // Every report at C's centre, 2.56e-4 m³: half a class from either limit.
        let margin = p["class_margin"].as_f64().unwrap();
        assert!((margin - 0.5).abs() < 1e-6, "{p}");
        assert!(p["reports"].as_u64().unwrap() >= 3);
        assert!(p["last_seen"].as_str().unwrap().ends_with('Z'));
        assert_eq!(f["geometry"]["coordinates"][0].as_array().unwrap().len(), 7);
    }
    // bbox filters; a bad one is refused.
    assert!(features(hport, "?bbox=0,0,1,1").is_empty());
    assert_eq!(
        features(hport, "?bbox=5.7,45.18,5.75,45.2").len(),
        tiles.len()
    );
    assert_eq!(http(hport, "GET", "/api/v1/map?bbox=1,2", &[], "").0, 400);
    let first = tiles[0]["properties"]["tile"].as_str().unwrap().to_string();
    let (status, body) = http(hport, "GET", &format!("/api/v1/tiles/{first}"), &[], "");
    assert_eq!(status, 200, "{body}");
    assert_eq!(http(hport, "GET", "/api/v1/tiles/zz", &[], "").0, 400);
    // The queryable answers every tile, decodable.
    let replies: Vec<_> = session
        .get("roadprof/map/**")
        .wait()
        .unwrap()
        .iter()
        .filter_map(|r| {
            r.result()
                .ok()
                .map(|s| decode_tile(&s.payload().to_bytes()).unwrap())
        })
        .collect();
    assert_eq!(replies.len(), tiles.len());
    assert!(
        replies
            .iter()
            .any(|t| t.vehicles == 3 && t.class == Some(WireClass::C))
    );
    let elsewhere = session.get("roadprof/map/**?bbox=0,0,1,1").wait().unwrap();
    assert_eq!(elsewhere.iter().filter(|r| r.result().is_ok()).count(), 0);
    let here = session
        .get("roadprof/map/**?bbox=5.7,45.18,5.75,45.2")
        .wait()
        .unwrap();
    assert_eq!(
        here.iter().filter(|r| r.result().is_ok()).count(),
        tiles.len()
    );
    let (status, metrics) = http(hport, "GET", "/metrics", &[], "");
    assert_eq!(status, 200);
    assert!(
        metrics.contains(&format!("roadprof_map_segments_total {sent}")),
        "{metrics}"
    );
    assert!(
        metrics.contains("roadprof_map_dropped_total{reason=\"wrong_vehicle\"} 1"),
        "{metrics}"
    );
    assert_eq!(http(hport, "GET", "/health", &[], "").0, 200);
    // SIGKILL: what was counted is there after a restart.
    signal(m.child.id(), "KILL");
    m.wait_exit(SHORT);
    let (_m2, hport2) = map(rport, &store, &["--region", "5.6,45.1,5.9,45.3"]);
    assert_eq!(map_stats(hport2)["segments"].as_u64(), Some(sent));
    let after = features(hport2, "");
    let props = |v: &[serde_json::Value]| -> Vec<String> {
        v.iter().map(|f| f["properties"].to_string()).collect()
    };
    assert_eq!(props(&after), props(&tiles));
}

#[test]
fn instances_split_the_tiles_by_region() {
    let site = Site::new("mapsplit");
    let (dir, rport) = (&site.dir, site.rport);
    let grenoble = roadprof_map::tiles::Tile::at(LAT, LON).unwrap();
    let paris = roadprof_map::tiles::Tile::at(48.85, 2.35).unwrap();
    assert_ne!(grenoble.region(), paris.region());
    let tiles_a = format!("roadprof/map/{}/**", grenoble.region());
    let tiles_b = format!("roadprof/map/{}/**", paris.region());
    let (_a, ha) = map(rport, &dir.join("a"), &["--tiles", &tiles_a]);
    let (_b, hb) = map(rport, &dir.join("b"), &["--tiles", &tiles_b]);
    let session = client(rport);
    std::thread::sleep(Duration::from_millis(500));
    for (k, (lat, lon)) in [(LAT, LON), (48.85, 2.35)].into_iter().enumerate() {
        let seg = northbound_segment("veh-s", k, lat, lon, WireClass::B, 2.0);
        put(
            &session,
            "roadprof/veh-s/FL/segment",
            encode_segment(&seg).as_bytes(),
        );
    }
    for (port, tile) in [(ha, grenoble), (hb, paris)] {
        eventually("each instance has its region's segment", SHORT, || {
            let s = map_stats(port);
            (s["segments"].as_u64() == Some(1) && s["not_mine"].as_u64() == Some(1)).then_some(())
        });
        let f = features(port, "");
        let region = tile.region();
        assert!(!f.is_empty());
        for t in &f {
            let id = t["properties"]["tile"].as_str().unwrap();
            assert_eq!(
                roadprof_map::tiles::Tile::parse(id).unwrap().region(),
                region
            );
        }
    }
    // One query over the whole map is answered by both instances, each for its own tiles.
    let replies = session
        .get("roadprof/map/**")
        .wait()
        .unwrap()
        .iter()
        .filter(|r| r.result().is_ok())
        .count();
    let total = features(ha, "").len() + features(hb, "").len();
    assert_eq!(replies, total);
}

#[test]
fn a_damaged_store_is_refused_at_start() {
    let id = unique("mapdamaged");
    let dir = scratch(&id);
    let store = dir.join("store");
    std::fs::create_dir_all(&store).unwrap();
    std::fs::write(store.join("map.redb"), vec![0x5a_u8; 16_384]).unwrap();
    let mut p = Proc::start(
        roadprof(),
        &[
            "map".into(),
            "--http".into(),
            format!("127.0.0.1:{}", free_port()),
            "--store".into(),
            store.display().to_string(),
        ],
    );
    let code = p.wait_exit(SHORT);
    assert_ne!(code, Some(0));
    let text = p.text();
    assert!(
        text.contains("damaged") && text.contains("map.redb"),
        "{text}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
#[ignore = "needs chromium (.ci/install-test-deps.sh); scripts/test.sh runs it"]
fn the_page_draws_every_tile_in_headless_chromium() {
    require("chromium", &["--version"]);
    let site = Site::new("mappage");
    let (dir, rport) = (&site.dir, site.rport);
    let (_m, hport) = map(rport, &dir.join("store"), &[]);
    let session = client(rport);
    std::thread::sleep(Duration::from_millis(500));
    for k in 0..5 {
        let lat = LAT + k as f64 * 100.0 / 111_195.0;
        let class = if k < 3 { WireClass::B } else { WireClass::E };
        let seg = northbound_segment("veh-p", k, lat, LON, class, 2.0 + k as f64 * 5.0);
        put(
            &session,
            "roadprof/veh-p/FL/segment",
            encode_segment(&seg).as_bytes(),
        );
    }
    eventually("the segments", SHORT, || {
        (map_stats(hport)["segments"].as_u64() == Some(5)).then_some(())
    });
    let tiles = features(hport, "").len();
    let dom = chromium_dom(dir, hport, SHORT, &["--virtual-time-budget=5000"]);
    // Drawn polygons carry their tile id (the script's own text has a quote there instead).
    let drawn = dom.matches("<polygon data-tile=\"8").count();
    assert_eq!(drawn, tiles, "polygons drawn vs tiles served");
    assert!(dom.contains("data-class=\"B\"") && dom.contains("data-class=\"E\""));
    assert!(dom.contains(&format!("{tiles} tiles")), "{dom}");
    assert!(
        !dom.contains("src=\"http"),
        "the page loads nothing from outside"
    );
}

/// The whole path with the real estimator: `roadprof up` (four corners on the simulator, its
/// gateway a Zenoh client of the router) → router → map.
#[test]
fn a_simulated_car_s_segments_reach_the_map_through_the_router() {
    let site = Site::new("mapcar");
    let (id, dir, rport) = (&site.id, &site.dir, site.rport);
    let (_m, hport) = map(
        rport,
        &dir.join("store"),
        &["--region", "5.6,45.1,5.9,45.3"],
    );
    let (gw_http, gw_listen) = (free_port(), free_port());
    let config = dir.join("roadprof.toml");
    std::fs::write(
        &config,
        format!(
            "[pipeline]\nvehicle_id = \"{id}\"\ncorners = 4\n[iceoryx2]\nprefix = \"{}\"\n\
             [acquisition]\nduration_s = 60.0\nrate = \"max\"\n\
             [gateway.http]\nlisten = \"127.0.0.1:{gw_http}\"\n\
             [gateway.zenoh]\nmode = \"client\"\nlisten = [\"tcp/127.0.0.1:{gw_listen}\"]\nconnect = [\"tcp/127.0.0.1:{rport}\"]\n",
            prefix(id)
        ),
    )
    .unwrap();
    let mut up = Proc::start(
        roadprof(),
        &[
            "up".into(),
            "--config".into(),
            config.display().to_string(),
            "--quiet".into(),
        ],
    );
    assert_eq!(
        up.wait_exit(Duration::from_secs(300)),
        Some(0),
        "{}",
        up.text()
    );
    // Every corner's segments of the drive (at least ~7 × 4 of 100 m), committed.
    let s = eventually("the car's segments on the map", SHORT, || {
        let s = map_stats(hport);
        (s["segments"].as_u64()? >= 20).then_some(s)
    });
    let dropped = dropped_total(&s);
    assert_eq!(dropped, 0, "{s}");
    let tiles = features(hport, "");
    assert!(tiles.len() >= 10, "{} tiles", tiles.len());
    for f in &tiles {
        let p = &f["properties"];
        assert_eq!(p["vehicles"].as_u64(), Some(1), "{p}");
        let class = p["class"].as_str().unwrap_or("-");
        assert!("ABCDEFGH".contains(class), "{p}");
    }
    assert!(
        tiles
            .iter()
            .any(|f| f["properties"]["iri_m_per_km"].as_f64().is_some())
    );
}
