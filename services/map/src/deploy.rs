//! The deployment path vehicles → router(s) → map: Zenoh configurations for routers that
//! listen on TLS only, require client certificates signed by the fleet CA (mutual TLS), and
//! deny whatever their access control does not allow.
//!
//! Zenoh's access control (1.10) names subjects by a certificate's common name
//! (`cert_common_names`) and has no per-subject placeholder in key expressions (a rule cannot
//! say "under the subject's own id"), so a router's configuration carries one subject and one
//! rule per vehicle: [`router_config`] writes it for a list of vehicle ids.
//!
//! Who may do what (flows are seen from the router: `ingress` = what the remote sends,
//! `egress` = what the router forwards to it; a rule's key expression must include the
//! message's):
//!
//! | who (certificate CN) | ingress | egress |
//! |---|---|---|
//! | vehicle `<id>` | `put`, `delete`, `declare_queryable`, `reply`, `liveliness_token` under `roadprof/<id>/**` | `query` under `roadprof/<id>/**`; `declare_subscriber` under `roadprof/**` (which expressions are subscribed, so the vehicle's session sends its data at all) |
//! | map | `declare_subscriber` on `roadprof/*/*/segment`; `declare_queryable`, `reply`, `put`, `delete`, `liveliness_token` under `roadprof/map/**` | `put`, `delete` on `roadprof/*/*/segment`; `query` under `roadprof/map/**` |
//! | dashboard | `declare_subscriber`, `query`, `declare_liveliness_subscriber`, `liveliness_query` under `roadprof/**` | `put`, `delete`, `reply`, `liveliness_token` under `roadprof/**` |
//! | another router of the mesh | everything | everything |
//!
//! Anyone else, and anything not listed, is denied; a client without a certificate from the
//! fleet CA does not get a link at all.

use serde_json::{Value, json};

/// Why a deployment configuration could not be written.
#[derive(Debug, thiserror::Error)]
pub enum DeployError {
    /// An id or common name that cannot be a Zenoh key chunk or an ACL subject.
    #[error("{what} {value:?}: {reason}")]
    Name {
        /// What the name is (`vehicle id`, `map common name`, …).
        what: &'static str,
        /// The name given.
        value: String,
        /// Why it is refused.
        reason: &'static str,
    },
    /// The same common name given twice (two roles, or a vehicle listed twice).
    #[error("common name {0:?} given more than once: each certificate has one role")]
    Duplicate(String),
    /// Nothing to listen on or no one to serve.
    #[error("{0}")]
    Incomplete(&'static str),
}

/// The TLS files of one Zenoh node (paths as the node will open them: relative paths are
/// relative to the node's working directory).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TlsFiles {
    /// The fleet CA's certificate (PEM): what the other side's certificate must be signed by.
    pub ca: String,
    /// This node's certificate (PEM).
    pub certificate: String,
    /// This node's private key (PEM).
    pub private_key: String,
}

/// One router of a deployment.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RouterPlan {
    /// TLS endpoints to listen on, e.g. `tls/0.0.0.0:7447`.
    pub listen: Vec<String>,
    /// TLS endpoints of other routers of the mesh to connect to.
    pub connect: Vec<String>,
    /// The router's TLS files (its certificate serves both listening and connecting).
    pub tls: TlsFiles,
    /// Vehicle ids, each the common name of that vehicle's certificate.
    pub vehicles: Vec<String>,
    /// Common names of the map services' certificates.
    pub maps: Vec<String>,
    /// Common names of the dashboards' certificates.
    pub dashboards: Vec<String>,
    /// Common names of the other routers' certificates (the mesh).
    pub routers: Vec<String>,
}

/// What a client session is, for [`client_config`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClientRole {
    /// A vehicle (its gateway, or the fleet simulator for one vehicle).
    Vehicle,
    /// A map service.
    Map,
    /// A dashboard.
    Dashboard,
}

impl ClientRole {
    /// The role's name as the command line spells it.
    pub fn name(self) -> &'static str {
        match self {
            ClientRole::Vehicle => "vehicle",
            ClientRole::Map => "map",
            ClientRole::Dashboard => "dashboard",
        }
    }
}

/// Checks that `value` can be a certificate common name and, for a vehicle, a key chunk.
fn check_name(what: &'static str, value: &str, key_chunk: bool) -> Result<(), DeployError> {
    let refuse = |reason| {
        Err(DeployError::Name {
            what,
            value: value.to_string(),
            reason,
        })
    };
    if value.is_empty() {
        return refuse("empty");
    }
    if value.len() > 64 {
        return refuse("longer than 64 bytes (the limit of a certificate's common name)");
    }
    if value.chars().any(|c| c.is_control() || c.is_whitespace()) {
        return refuse("has whitespace or control characters");
    }
    if key_chunk
        && value
            .chars()
            .any(|c| matches!(c, '/' | '*' | '$' | '?' | '#'))
    {
        return refuse("has one of / * $ ? # (it must be one chunk of a Zenoh key)");
    }
    Ok(())
}

/// A vehicle id list file: one id a line; blank lines and `#` comments are skipped.
pub fn parse_vehicle_list(text: &str) -> Result<Vec<String>, DeployError> {
    let mut ids = Vec::new();
    for line in text.lines() {
        let id = line.split('#').next().unwrap_or("").trim();
        if id.is_empty() {
            continue;
        }
        check_name("vehicle id", id, true)?;
        ids.push(id.to_string());
    }
    Ok(ids)
}

/// One ACL rule.
fn rule(id: &str, flow: &str, messages: &[&str], key_exprs: &[&str]) -> Value {
    json!({
        "id": id,
        "messages": messages,
        "flows": [flow],
        "permission": "allow",
        "key_exprs": key_exprs,
    })
}

/// The `transport/link` section shared by routers and clients: TLS only, mutual.
fn tls_link(tls: &TlsFiles, listen: bool) -> Value {
    let mut t = json!({
        "root_ca_certificate": tls.ca,
        "connect_certificate": tls.certificate,
        "connect_private_key": tls.private_key,
        "enable_mtls": true,
        "verify_name_on_connect": true,
        "close_link_on_expiration": true,
    });
    if listen && let Some(map) = t.as_object_mut() {
        map.insert("listen_certificate".into(), json!(tls.certificate));
        map.insert("listen_private_key".into(), json!(tls.private_key));
    }
    json!({ "protocols": ["tls"], "tls": t })
}

/// The router's access control for `plan` (see the module's table).
pub fn access_control(plan: &RouterPlan) -> Result<Value, DeployError> {
    let mut seen = std::collections::BTreeSet::new();
    let mut unique = |cn: &str| {
        if seen.insert(cn.to_string()) {
            Ok(())
        } else {
            Err(DeployError::Duplicate(cn.to_string()))
        }
    };
    for v in &plan.vehicles {
        check_name("vehicle id", v, true)?;
        unique(v)?;
    }
    for (what, names) in [
        ("map common name", &plan.maps),
        ("dashboard common name", &plan.dashboards),
        ("router common name", &plan.routers),
    ] {
        for n in names {
            check_name(what, n, false)?;
            unique(n)?;
        }
    }

    let mut rules = Vec::new();
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    if !plan.vehicles.is_empty() {
        // What every vehicle may hear: which expressions are subscribed (a client session
        // sends a put only where a subscriber is declared), not the data.
        rules.push(rule(
            "vehicles-hear-interest",
            "egress",
            &["declare_subscriber"],
            &["roadprof/**"],
        ));
        subjects.push(json!({ "id": "vehicles", "cert_common_names": plan.vehicles }));
        policies.push(json!({ "rules": ["vehicles-hear-interest"], "subjects": ["vehicles"] }));
    }
    for v in &plan.vehicles {
        let own = format!("roadprof/{v}/**");
        let (sends, hears, subject) = (
            format!("vehicle-{v}-sends"),
            format!("vehicle-{v}-hears"),
            format!("vehicle-{v}"),
        );
        rules.push(rule(
            &sends,
            "ingress",
            &[
                "put",
                "delete",
                "declare_queryable",
                "reply",
                "liveliness_token",
            ],
            &[&own],
        ));
        rules.push(rule(&hears, "egress", &["query"], &[&own]));
        subjects.push(json!({ "id": subject, "cert_common_names": [v] }));
        policies.push(json!({ "rules": [sends, hears], "subjects": [subject] }));
    }
    if !plan.maps.is_empty() {
        rules.push(rule(
            "map-subscribes",
            "ingress",
            &["declare_subscriber"],
            &["roadprof/*/*/segment"],
        ));
        rules.push(rule(
            "map-serves",
            "ingress",
            &[
                "declare_queryable",
                "reply",
                "put",
                "delete",
                "liveliness_token",
            ],
            &["roadprof/map/**"],
        ));
        rules.push(rule(
            "map-receives",
            "egress",
            &["put", "delete"],
            &["roadprof/*/*/segment"],
        ));
        rules.push(rule(
            "map-is-asked",
            "egress",
            &["query"],
            &["roadprof/map/**"],
        ));
        subjects.push(json!({ "id": "maps", "cert_common_names": plan.maps }));
        policies.push(json!({
            "rules": ["map-subscribes", "map-serves", "map-receives", "map-is-asked"],
            "subjects": ["maps"],
        }));
    }
    if !plan.dashboards.is_empty() {
        rules.push(rule(
            "dashboard-asks",
            "ingress",
            &[
                "declare_subscriber",
                "query",
                "declare_liveliness_subscriber",
                "liveliness_query",
            ],
            &["roadprof/**"],
        ));
        rules.push(rule(
            "dashboard-receives",
            "egress",
            &["put", "delete", "reply", "liveliness_token"],
            &["roadprof/**"],
        ));
        subjects.push(json!({ "id": "dashboards", "cert_common_names": plan.dashboards }));
        policies.push(json!({
            "rules": ["dashboard-asks", "dashboard-receives"],
            "subjects": ["dashboards"],
        }));
    }
    if !plan.routers.is_empty() {
        let all = [
            "put",
            "delete",
            "declare_subscriber",
            "query",
            "reply",
            "declare_queryable",
            "liveliness_token",
            "liveliness_query",
            "declare_liveliness_subscriber",
        ];
        rules.push(rule("mesh-in", "ingress", &all, &["**"]));
        rules.push(rule("mesh-out", "egress", &all, &["**"]));
        subjects.push(json!({ "id": "routers", "cert_common_names": plan.routers }));
        policies.push(json!({ "rules": ["mesh-in", "mesh-out"], "subjects": ["routers"] }));
    }
    Ok(json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }))
}

/// The router's Zenoh configuration (JSON5; written as JSON, which JSON5 reads) for `plan`:
/// router mode, TLS listeners only with client certificates required, no scouting, no
/// plugins, and the access control of [`access_control`].
pub fn router_config(plan: &RouterPlan) -> Result<String, DeployError> {
    if plan.listen.is_empty() {
        return Err(DeployError::Incomplete(
            "a router needs at least one endpoint to listen on (tls/HOST:PORT)",
        ));
    }
    if plan.vehicles.is_empty() && plan.maps.is_empty() && plan.dashboards.is_empty() {
        return Err(DeployError::Incomplete(
            "a router with no vehicle, map or dashboard would deny everything",
        ));
    }
    let config = json!({
        "mode": "router",
        "listen": { "endpoints": plan.listen },
        "connect": { "endpoints": plan.connect },
        "scouting": { "multicast": { "enabled": false }, "gossip": { "enabled": false } },
        "plugins_loading": { "enabled": false },
        "transport": {
            "unicast": { "max_sessions": crate::link::ROUTER_MAX_SESSIONS },
            "link": tls_link(&plan.tls, true),
        },
        "access_control": access_control(plan)?,
    });
    Ok(format!(
        "// Zenoh router of a roadprof fleet, written by `roadprof zenoh-config router`.\n\
         // TLS only, client certificates required (fleet CA), access control: default deny,\n\
         // {} vehicle(s) each under roadprof/<its id>/**, {} map(s), {} dashboard(s), {} router(s).\n\
         // Regenerate it when the vehicle list changes (Zenoh has no per-subject placeholder).\n{}\n",
        plan.vehicles.len(),
        plan.maps.len(),
        plan.dashboards.len(),
        plan.routers.len(),
        serde_json::to_string_pretty(&config).unwrap_or_default()
    ))
}

/// A client session's Zenoh configuration (JSON5) for `role`: client mode connected to the
/// `connect` routers over TLS with this client's certificate, no scouting.
pub fn client_config(
    role: ClientRole,
    connect: &[String],
    tls: &TlsFiles,
) -> Result<String, DeployError> {
    if connect.is_empty() {
        return Err(DeployError::Incomplete(
            "a client needs at least one router to connect to (tls/HOST:PORT)",
        ));
    }
    let config = json!({
        "mode": "client",
        "listen": { "endpoints": [] },
        "connect": { "endpoints": connect },
        "scouting": { "multicast": { "enabled": false }, "gossip": { "enabled": false } },
        "transport": { "link": tls_link(tls, false) },
    });
    Ok(format!(
        "// Zenoh client ({}) of a roadprof fleet, written by `roadprof zenoh-config client`.\n{}\n",
        role.name(),
        serde_json::to_string_pretty(&config).unwrap_or_default()
    ))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn plan() -> RouterPlan {
        RouterPlan {
            listen: vec!["tls/127.0.0.1:7447".into()],
            connect: vec![],
            tls: TlsFiles {
                ca: "ca.pem".into(),
                certificate: "router.pem".into(),
                private_key: "router.key".into(),
            },
            vehicles: vec!["v0001".into(), "v0002".into()],
            maps: vec!["map".into()],
            dashboards: vec!["dashboard".into()],
            routers: vec![],
        }
    }

    #[test]
    fn router_config_is_zenoh_config() {
        let text = router_config(&plan()).unwrap();
        let c = zenoh::Config::from_json5(&text).unwrap();
        let acl = c.get_json("access_control").unwrap();
        assert!(acl.contains("roadprof/v0002/**"), "{acl}");
        assert!(acl.contains("\"deny\""), "{acl}");
        let mtls = c.get_json("transport/link/tls/enable_mtls").unwrap();
        assert_eq!(mtls, "true");
        let client = client_config(
            ClientRole::Vehicle,
            &["tls/localhost:7447".into()],
            &plan().tls,
        )
        .unwrap();
        zenoh::Config::from_json5(&client).unwrap();
    }

    #[test]
    fn names_are_checked() {
        let mut p = plan();
        p.vehicles.push("v/3".into());
        assert!(matches!(
            router_config(&p),
            Err(DeployError::Name {
                what: "vehicle id",
                ..
            })
        ));
        let mut p = plan();
        p.dashboards.push("v0001".into());
        assert!(matches!(router_config(&p), Err(DeployError::Duplicate(_))));
        let ids = parse_vehicle_list("# fleet\nv0001\n\n v0002 # spare\n").unwrap();
        assert_eq!(ids, ["v0001", "v0002"]);
        assert!(parse_vehicle_list("v*").is_err());
        let mut p = plan();
        p.listen.clear();
        assert!(matches!(router_config(&p), Err(DeployError::Incomplete(_))));
    }
}
