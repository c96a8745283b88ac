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

/// `key=value` lines of a systemd unit, in order (comments and section headers skipped).
fn unit_lines(text: &str) -> Vec<(String, String)> {
    text.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#') && !l.starts_with('['))
        .filter_map(|l| l.split_once('='))
        .map(|(k, v)| (k.trim().to_string(), v.trim().to_string()))
        .collect()
}

fn unit_value<'a>(lines: &'a [(String, String)], key: &str) -> Vec<&'a str> {
    lines
        .iter()
        .filter(|(k, _)| k == key)
        .map(|(_, v)| v.as_str())
        .collect()
}

/// The sandbox every unit shares: the same values in each (the gateway differs only in the
/// address families and the loopback allowance it needs for HTTP and Zenoh).
const SANDBOX: [&str; 25] = [
    "User",
    "Group",
    "NoNewPrivileges",
    "CapabilityBoundingSet",
    "AmbientCapabilities",
    "ProtectSystem",
    "ProtectHome",
    "PrivateTmp",
    "ReadWritePaths",
    "ReadOnlyPaths",
    "ProtectKernelTunables",
    "ProtectKernelModules",
    "ProtectKernelLogs",
    "ProtectControlGroups",
    "ProtectClock",
    "ProtectHostname",
    "ProtectProc",
    "IPAddressDeny",
    "RestrictNamespaces",
    "RestrictSUIDSGID",
    "LockPersonality",
    "MemoryDenyWriteExecute",
    "SystemCallArchitectures",
    "SystemCallFilter",
    "RuntimeDirectory",
];

#[test]
fn every_service_has_a_sandboxed_unit_in_the_target() {
    let target = unit_lines(&deploy("systemd/roadprof.target"));
    let wants: Vec<&str> = unit_value(&target, "Wants")
        .iter()
        .flat_map(|v| v.split_whitespace())
        .collect();
    let reference = unit_lines(&deploy("systemd/roadprof-observer.service"));
    for service in [
        "acquisition",
        "observer",
        "classifier",
        "vehicle",
        "gateway",
    ] {
        let name = format!("roadprof-{service}.service");
        assert!(
            wants.contains(&name.as_str()),
            "roadprof.target does not want {name}"
        );
        let unit = unit_lines(&deploy(&format!("systemd/{name}")));
        let exec = unit_value(&unit, "ExecStart");
        assert_eq!(exec.len(), 1, "{name}: {exec:?}");
        assert!(
            exec[0].starts_with(&format!("/usr/local/bin/roadprof-{service} ")),
            "{name}: {}",
            exec[0]
        );
        // Every service uses the same boot file and iceoryx2 root, or they would not meet.
        assert!(
            exec[0].contains("--config /etc/roadprof/roadprof.toml")
                && exec[0].contains("--iox-root /run/roadprof/iceoryx2/"),
            "{name}: {}",
            exec[0]
        );
        assert_eq!(unit_value(&unit, "PartOf"), ["roadprof.target"], "{name}");
        assert_eq!(unit_value(&unit, "WantedBy"), ["roadprof.target"], "{name}");
        assert_eq!(
            unit_value(&unit, "RestartPreventExitStatus"),
            ["2"],
            "{name}"
        );
        for key in SANDBOX {
            let want = unit_value(&reference, key);
            assert_eq!(want.len(), 1, "observer unit: {key}");
            assert_eq!(unit_value(&unit, key), want, "{name}: {key}");
        }
        if service == "observer" {
            // Its design cache lives in the directory systemd makes for it.
            assert_eq!(unit_value(&unit, "CacheDirectory"), ["roadprof"], "{name}");
            assert!(
                exec[0].contains("--design-cache /var/cache/roadprof/"),
                "{name}: {}",
                exec[0]
            );
        }
        let families = unit_value(&unit, "RestrictAddressFamilies");
        let allow = unit_value(&unit, "IPAddressAllow");
        if service == "gateway" {
            assert_eq!(families, ["AF_UNIX AF_INET AF_INET6"], "{name}");
            // The default [gateway] addresses are loopback; nothing wider by default.
            assert_eq!(allow, ["localhost"], "{name}");
            assert!(DEFAULT_HTTP_LISTEN.starts_with("127.0.0.1:"));
        } else {
            assert_eq!(families, ["AF_UNIX"], "{name}");
            assert!(allow.is_empty(), "{name}: {allow:?}");
        }
    }
}
