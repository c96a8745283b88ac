//! The deploy files agree with the gateway: the Zenoh configs are valid Zenoh 1.10 configs, the
//! Prometheus target is the gateway's default address, and every metric the Grafana dashboard
//! queries is one the gateway exports.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use roadprof_estimator::iso8608::IsoClass;
use roadprof_gateway::config::DEFAULT_HTTP_LISTEN;
use roadprof_gateway::model::{Corner, Counters, PIPELINE_SERVICES};
use roadprof_gateway::testing::{default_effective, settings_responder, state};
use roadprof_gateway::{GatewayConfig, Shared};

fn deploy(path: &str) -> String {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../deploy")
        .join(path);
    std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn zenoh_configs_are_valid() {
    for file in [
        "zenoh/zenohd-cloud.json5",
        "zenoh/access-control-read-only.json5",
    ] {
        let text = deploy(file);
        let config = zenoh::Config::from_json5(&text).unwrap_or_else(|e| panic!("{file}: {e}"));
        let acl = config.get_json("access_control").unwrap();
        assert!(acl.contains("\"enabled\":true"), "{file}: {acl}");
        assert!(acl.contains("\"default_permission\":\"deny\""), "{file}");
        assert!(acl.contains("roadprof/**"), "{file}");
        // Dashboards never get to put, delete or declare a queryable (ingress).
        assert!(!text.contains("\"**\""), "{file}: a rule on every key");
    }
    let router = zenoh::Config::from_json5(&deploy("zenoh/zenohd-cloud.json5")).unwrap();
    assert_eq!(router.get_json("mode").unwrap(), "\"router\"");
    assert_eq!(
        router.get_json("scouting/multicast/enabled").unwrap(),
        "false"
    );
}

#[test]
fn prometheus_scrapes_the_default_address() {
    let text = deploy("prometheus/prometheus.yml");
    assert!(text.contains(&format!("\"{DEFAULT_HTTP_LISTEN}\"")));
    assert!(text.contains("metrics_path: /metrics"));
}

#[tokio::test]
async fn grafana_queries_only_exported_metrics() {
    let shared = Shared::new(
        "car",
        GatewayConfig::default(),
        settings_responder(default_effective()),
    );
    shared.record_state(&state(Corner::FL, 1, Some(IsoClass::C)));
    for k in PIPELINE_SERVICES {
        shared.record_heartbeat(k, Counters::default());
    }
    let metrics = shared.render_metrics();
    let dashboard: serde_json::Value =
        serde_json::from_str(&deploy("grafana/roadprof.json")).unwrap();
    let text = dashboard.to_string();
    let mut names: Vec<&str> = text
        .match_indices("roadprof_")
        .map(|(i, _)| {
            let rest = &text[i..];
            let end = rest
                .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
                .unwrap_or(rest.len());
            &rest[..end]
        })
        .collect();
    names.sort();
    names.dedup();
    assert!(names.len() >= 10, "{names:?}");
    for name in names {
        assert!(
            metrics.contains(&format!("\n{name}{{")) || metrics.contains(&format!("\n{name} ")),
            "the dashboard queries {name}, which /metrics does not export"
        );
    }
}
