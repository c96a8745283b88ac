//! System tests of the gateway with the real parts: `roadprof up` (and so the real service
//! binaries over iceoryx2) with the gateway, and the real external clients: a Python
//! eclipse-zenoh subscriber, Debian's Prometheus and headless Chromium.
//!
//! The external programs come from `.ci/install-test-deps.sh`. These tests are `#[ignore]`d so
//! that a plain `cargo test` does not need them; `scripts/test.sh` installs the programs and
//! runs them with `--ignored`, and a test whose program is missing fails and says which. Unique vehicle id, iceoryx2
//! prefix and ports per test; every wait bounded; no assertion on time.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crate::common;
use common::*;

const LONG: Duration = Duration::from_secs(300);
const SHORT: Duration = Duration::from_secs(60);
const TOKEN: &str = "gateway-test-token";

/// The workspace root (this package is `services/cli`).
fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A boot configuration for test `id`: its own vehicle, iceoryx2 prefix and ports.
fn write_config(dir: &Path, id: &str, corners: usize, http: u16, zenoh: &str) -> PathBuf {
    let path = dir.join("roadprof.toml");
    std::fs::write(
        &path,
        format!(
            r#"[pipeline]
vehicle_id = "{id}"
corners = {corners}
[iceoryx2]
prefix = "{prefix}"
[gateway.http]
listen = "127.0.0.1:{http}"
token = "{TOKEN}"
[gateway.zenoh]
{zenoh}
"#,
            prefix = prefix(id)
        ),
    )
    .unwrap();
    path
}

fn up(config: &Path, extra: &[&str]) -> Proc {
    let mut args = vec![
        "up".to_string(),
        "--config".into(),
        config.display().to_string(),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    Proc::start(roadprof(), &args)
}

/// Classes per drive time of an estimate CSV (`-` = none).
fn reference_classes(csv: &Path) -> Vec<(f64, Option<String>)> {
    reference_column(csv, "class")
        .into_iter()
        .map(|(t, c)| (t, (c != "-").then_some(c)))
        .collect()
}

/// One column of an estimate CSV per drive time, as text.
fn reference_column(csv: &Path, column: &str) -> Vec<(f64, String)> {
    let text = std::fs::read_to_string(csv).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let t = header.iter().position(|h| *h == "t_s").unwrap();
    let c = header.iter().position(|h| *h == column).unwrap();
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[t].parse().unwrap(), f[c].to_string())
        })
        .collect()
}

fn runs<T: PartialEq + Clone>(v: &[T]) -> Vec<T> {
    let mut out: Vec<T> = Vec::new();
    for x in v {
        if out.last() != Some(x) {
            out.push(x.clone());
        }
    }
    out
}

#[test]
#[ignore = "needs python3 with eclipse-zenoh (.ci/install-test-deps.sh); scripts/test.sh runs it"]
fn python_subscriber_receives_the_drive_with_the_classes_of_offline_replay() {
    require("python3", &["-c", "import zenoh"]);
    let id = unique("gwpy");
    let dir = scratch(&id);
    let drive = simulate(&dir, "drive", "random-iso", 4);
    let reference = dir.join("reference.csv");
    replay(&drive, &reference);
    let expected = reference_classes(&reference);
    let wheels: BTreeMap<u64, (f64, f64)> = reference_column(&reference, "m_us_kg")
        .into_iter()
        .zip(reference_column(&reference, "k_t_n_per_m"))
        .map(|((t, m_us), (_, k_t))| (t.to_bits(), (m_us.parse().unwrap(), k_t.parse().unwrap())))
        .collect();
    let biases: BTreeMap<u64, f64> = reference_column(&reference, "body_accel_bias_mps2")
        .into_iter()
        .map(|(t, b)| (t.to_bits(), b.parse().unwrap()))
        .collect();
    // The subscriber listens, the gateway connects to it: it is there before the first state.
    let zport = free_port();
    let config = write_config(
        &dir,
        &id,
        1,
        free_port(),
        &format!("listen = []\nconnect = [\"tcp/127.0.0.1:{zport}\"]"),
    );
    let received = dir.join("states.jsonl");
    let mut python = Proc::start(
        Path::new("python3"),
        &[
            workspace()
                .join("examples/python/subscriber.py")
                .display()
                .to_string(),
            "--listen".into(),
            format!("tcp/127.0.0.1:{zport}"),
            "--vehicle".into(),
            id.clone(),
            "--jsonl".into(),
            received.display().to_string(),
            "--exit-when-gone".into(),
            "--timeout".into(),
            "280".into(),
        ],
    );
    python.wait_line("subscribed to", SHORT);
    let mut pipeline = up(
        &config,
        &[
            "--source",
            &format!("csv:{}", drive.display()),
            "--rate",
            "max",
            "--quiet",
        ],
    );
    assert_eq!(pipeline.wait_exit(LONG), Some(0), "{}", pipeline.text());
    assert!(pipeline.text().contains("live page"), "{}", pipeline.text());
    // The subscriber ends when the gateway's liveliness token goes away.
    assert_eq!(python.wait_exit(LONG), Some(0), "{}", python.text());
    assert!(python.text().contains("gateway gone"), "{}", python.text());

    let by_time: BTreeMap<u64, Option<String>> = expected
        .iter()
        .map(|(t, c)| (t.to_bits(), c.clone()))
        .collect();
    let text = std::fs::read_to_string(&received).unwrap();
    let mut got = Vec::new();
    for line in text.lines() {
        let m = json(line);
        assert_eq!(m["v"], 1);
        assert_eq!(m["corner"], "FL");
        let t = m["t_s"].as_f64().unwrap();
        let class = m["class"].as_str().map(str::to_string);
        let offline = by_time
            .get(&t.to_bits())
            .unwrap_or_else(|| panic!("a state at t = {t} s, which offline replay has not"));
        assert_eq!(&class, offline, "class at t = {t} s");
        // The wheel the observer's model used, bit for bit as offline.
        let wheel = (
            m["m_us_kg"].as_f64().unwrap(),
            m["k_t_n_per_m"].as_f64().unwrap(),
        );
        assert_eq!(wheel, wheels[&t.to_bits()], "wheel at t = {t} s");
        assert!(wheel.0 > 0.0 && wheel.1 > 0.0, "{wheel:?}");
        // And the body accelerometer's bias it took off (none on this clean drive).
        let bias = m["body_accel_bias_mps2"].as_f64().unwrap();
        assert_eq!(bias, biases[&t.to_bits()], "bias at t = {t} s");
        got.push((t, class));
    }
    // Every class change is published at once, so the subscriber saw every one, in order,
    // and the last state of the drive.
    let classes: Vec<Option<String>> = got.iter().map(|(_, c)| c.clone()).collect();
    let offline: Vec<Option<String>> = expected.iter().map(|(_, c)| c.clone()).collect();
    assert!(
        runs(&offline).len() > 3,
        "the drive should change class a few times"
    );
    assert_eq!(runs(&classes), runs(&offline));
    assert_eq!(got.last().map(|x| x.0), expected.last().map(|x| x.0));
    assert!(
        got.windows(2).all(|w| w[0].0 < w[1].0),
        "states out of order"
    );
    let left = leftovers(&prefix(&id));
    assert!(left.is_empty(), "iceoryx2 files left behind: {left:?}");
}

fn prometheus_query(port: u16, query: &str) -> Option<f64> {
    let q: String = query
        .bytes()
        .map(|b| {
            if b.is_ascii_alphanumeric() || b"_-.".contains(&b) {
                (b as char).to_string()
            } else {
                format!("%{b:02X}")
            }
        })
        .collect();
    let (status, body) = http(port, "GET", &format!("/api/v1/query?query={q}"), &[], "");
    if status != 200 {
        return None;
    }
    let v = json(&body);
    v["data"]["result"][0]["value"][1]
        .as_str()
        .and_then(|s| s.parse().ok())
}

#[test]
#[ignore = "needs prometheus and chromium (.ci/install-test-deps.sh); scripts/test.sh runs it"]
fn live_pipeline_prometheus_chromium_and_settings() {
    require("prometheus", &["--version"]);
    require("chromium", &["--version"]);
    let id = unique("gwlive");
    let dir = scratch(&id);
    let port = free_port();
    let zport = free_port();
    let config = write_config(
        &dir,
        &id,
        4,
        port,
        &format!("listen = [\"tcp/127.0.0.1:{zport}\"]"),
    );
    let mut pipeline = up(&config, &["--duration", "600", "--quiet"]);
    pipeline.wait_line("roadprof up: live page", SHORT);
    let corners = ["FL", "FR", "RL", "RR"];
    // Every corner has a class (the simulator drives at 20-100 km/h).
    eventually("a class on every corner", LONG, || {
        let (s, body) = http(port, "GET", "/api/v1/state", &[], "");
        let v = json(&body);
        let n = v["corners"]
            .as_array()?
            .iter()
            .filter(|c| c["class"].is_string())
            .count();
        (s == 200 && n == 4).then_some(())
    });
    assert_eq!(http(port, "GET", "/health", &[], "").0, 200);

    // The live page in a real browser shows every corner's class.
    let dom = chromium_dom(&dir, port, SHORT, &[]);
    for c in corners {
        let needle = format!("id=\"class-{c}\">");
        let at = dom
            .find(&needle)
            .unwrap_or_else(|| panic!("no class of {c} in the page:\n{dom}"));
        let letter = dom[at + needle.len()..].chars().next().unwrap();
        assert!(('A'..='H').contains(&letter), "{c}: {letter:?}");
        // The corner's line shows the observer model's masses and tyre.
        let needle = format!("id=\"detail-{c}\">");
        let at = dom
            .find(&needle)
            .unwrap_or_else(|| panic!("no detail of {c}"));
        let detail = &dom[at + needle.len()..];
        let detail = &detail[..detail.find('<').unwrap_or(detail.len())];
        assert!(
            detail.contains(" · m_s ") && detail.contains(" · m_us ") && detail.contains(" kN/m"),
            "{c}: {detail}"
        );
    }
    assert!(dom.contains("id=\"gd\""), "no Gd track");
    // The class bands are drawn by the page's script: it ran.
    assert!(
        dom.contains("<rect"),
        "the page's script did not run:\n{dom}"
    );

    // Prometheus with the deployed scrape config (target and interval adjusted).
    let scrape = std::fs::read_to_string(workspace().join("deploy/prometheus/prometheus.yml"))
        .unwrap()
        .replace("127.0.0.1:9650", &format!("127.0.0.1:{port}"))
        .replace("scrape_interval: 5s", "scrape_interval: 1s");
    std::fs::write(dir.join("prometheus.yml"), scrape).unwrap();
    let pport = free_port();
    let mut prometheus = Proc::start(
        Path::new("prometheus"),
        &[
            format!("--config.file={}", dir.join("prometheus.yml").display()),
            format!("--storage.tsdb.path={}", dir.join("tsdb").display()),
            format!("--web.listen-address=127.0.0.1:{pport}"),
        ],
    );
    prometheus.wait_line("Server is ready to receive web requests", SHORT);
    let deadline = Instant::now() + SHORT;
    while prometheus_query(pport, "up{job=\"roadprof\"}") != Some(1.0) {
        if Instant::now() >= deadline {
            let targets = http(pport, "GET", "/api/v1/targets", &[], "").1;
            panic!("Prometheus does not see the gateway up: {targets}");
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    eventually("roadprof_service_up of the classifier = 1", SHORT, || {
        (prometheus_query(
            pport,
            "roadprof_service_up{service=\"classifier\",vehicle=\"car\"}",
        )? == 1.0)
            .then_some(())
    });
    let states = eventually("a states counter", SHORT, || {
        prometheus_query(pport, "roadprof_states_total{corner=\"FL\"}").filter(|v| *v > 0.0)
    });
    assert!(states > 0.0);
    let tyre = eventually("the tyre stiffness of FL", SHORT, || {
        prometheus_query(
            pport,
            "roadprof_tyre_stiffness_newtons_per_meter{corner=\"FL\"}",
        )
        .filter(|v| v.is_finite())
    });
    assert!(tyre > 1e4, "k_t {tyre} N/m");
    let bias = eventually("the body accelerometer's bias of FL", SHORT, || {
        prometheus_query(
            pport,
            "roadprof_body_accelerometer_bias_meters_per_second_squared{corner=\"FL\"}",
        )
        .filter(|v| v.is_finite())
    });
    assert_eq!(
        bias, 0.0,
        "nothing is taken off this drive's clean accelerometer"
    );
    signal(prometheus.child.id(), "TERM");
    prometheus.wait_exit(SHORT);

    // Settings: the token, validation that changes nothing, a change the classifier shows.
    let auth = format!("Bearer {TOKEN}");
    let json_type = ("content-type", "application/json");
    let put_settings = |body: &str| {
        http(
            port,
            "PUT",
            "/api/v1/settings",
            &[json_type, ("authorization", &auth)],
            body,
        )
    };
    let before = http(port, "GET", "/api/v1/settings", &[], "");
    assert_eq!(before.0, 200, "{}", before.1);
    let body = r#"{"classifier":{"min_speed_mps":90}}"#;
    assert_eq!(
        http(port, "PUT", "/api/v1/settings", &[json_type], body).0,
        401
    );
    let (s, b) = put_settings(r#"{"observer":{"lambda":-3}}"#);
    assert_eq!(s, 400, "{b}");
    assert!(
        json(&b)["fields"][0]["field"]
            .as_str()
            .unwrap()
            .contains("lambda"),
        "{b}"
    );
    assert_eq!(
        http(port, "GET", "/api/v1/settings", &[], "").1,
        before.1,
        "a rejected change changed something"
    );
    // Standing-still threshold above the simulator's speeds: the classifier stops classifying.
    let (s, b) = put_settings(body);
    assert_eq!(s, 200, "{b}");
    assert_eq!(json(&b)["classifier"]["spatial"]["min_speed_mps"], 90.0);
    eventually("every corner standing after the change", SHORT, || {
        let v = json(&http(port, "GET", "/api/v1/state", &[], "").1);
        let all = v["corners"]
            .as_array()?
            .iter()
            .all(|c| c["class"].is_null() && c["status"] == "standing");
        all.then_some(())
    });
    let previous = json(&before.1)["classifier"]["spatial"]["min_speed_mps"].clone();
    let (s, b) = put_settings(&format!(
        r#"{{"classifier":{{"spatial":{{"min_speed_mps":{previous}}}}}}}"#
    ));
    assert_eq!(s, 200, "{b}");

    // Bad input: 4xx with a message, and the gateway keeps serving.
    let big = format!(
        r#"{{"observer":{{"paper":{{"lambda":0.9{}}}}}}}"#,
        "9".repeat(40_000)
    );
    for (what, body, want) in [
        ("oversized", big.as_str(), 413),
        ("malformed", "{\"classifier\": {", 400),
        (
            "unknown field",
            r#"{"classifier":{"spatial":{"colour":"red"}}}"#,
            400,
        ),
    ] {
        let (s, b) = put_settings(body);
        assert_eq!(s, want, "{what}: {b}");
        assert!(!json(&b)["error"].as_str().unwrap().is_empty(), "{what}");
    }
    assert_eq!(http(port, "GET", "/health", &[], "").0, 200);
    assert_eq!(http(port, "GET", "/api/v1/settings", &[], "").1, before.1);

    signal(pipeline.child.id(), "TERM");
    assert_eq!(pipeline.wait_exit(SHORT), Some(0), "{}", pipeline.text());
    let left = leftovers(&prefix(&id));
    assert!(left.is_empty(), "iceoryx2 files left behind: {left:?}");
}

/// The value of `series` (name and labels, exactly as exported) in an OpenMetrics text.
fn metric(text: &str, series: &str) -> Option<f64> {
    text.lines()
        .find_map(|l| l.strip_prefix(series)?.strip_prefix(' '))
        .and_then(|v| v.trim().parse().ok())
}

#[test]
fn a_stop_the_car_drove_through_reaches_the_metrics() {
    // Needs no external program: the gateway's own HTTP endpoint, read with a plain client.
    let id = unique("gwstop");
    let dir = scratch(&id);
    let full = simulate(&dir, "full", "urban", 3);
    let drive = dir.join("drive.csv");
    // The speed channel reads 0 for 8 s while the car drives at 8.6–10.4 m/s (rows 6 500–8 100
    // of the urban drive at seed 3): a stop for the speed, none for the accelerometers.
    edit_csv(&full, &drive, 16_000, &|i, col| {
        (col == "v_mps" && (6_500..8_100).contains(&i)).then(|| "0".to_string())
    });
    let port = free_port();
    let config = write_config(&dir, &id, 1, port, "listen = []");
    let source = format!("csv:{}", drive.display());
    // 1000 samples/s: the stop is over 8 s before the drive ends and the gateway with it.
    let mut pipeline = up(&config, &["--source", &source, "--rate", "1000", "--quiet"]);
    pipeline.wait_line("roadprof up: live page", SHORT);
    let series = r#"roadprof_moving_stops_total{corner="FL"}"#;
    let first = eventually("the moving-stops series", SHORT, || {
        let (s, body) = http(port, "GET", "/metrics", &[], "");
        (s == 200).then(|| metric(&body, series)).flatten()
    });
    assert_eq!(first, 0.0, "a stop counted before the drive reached it");
    let counted = eventually("the moving stop counted", SHORT, || {
        let (_, body) = http(port, "GET", "/metrics", &[], "");
        metric(&body, series).filter(|v| *v > 0.0)
    });
    assert_eq!(counted, 1.0, "one stop the car drove through");
    assert_eq!(pipeline.wait_exit(LONG), Some(0), "{}", pipeline.text());
    let left = leftovers(&prefix(&id));
    assert!(left.is_empty(), "iceoryx2 files left behind: {left:?}");
}
