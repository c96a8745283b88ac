//! Boot-time configuration of the gateway: the `[gateway]` section of `deploy/roadprof.toml`.
//!
//! Loaded once at start (`#[serde(default, deny_unknown_fields)]`, so a misspelt key is an
//! error, not a silently ignored one); live estimator settings are separate (`PUT
//! /api/v1/settings`). Other sections of the file belong to the other services and are ignored
//! here. Every key and its default is documented in `deploy/roadprof.toml`; a test parses that
//! file.

use std::net::SocketAddr;
use std::path::Path;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

use crate::model::{ServiceKind, service_from_name};

/// Where HTTP listens unless `[gateway.http] listen` says otherwise.
pub const DEFAULT_HTTP_LISTEN: &str = "127.0.0.1:9650";

/// Environment variable that supplies the settings token when the config has none.
pub const TOKEN_ENV: &str = "ROADPROF_TOKEN";

/// The `[gateway]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct GatewayConfig {
    /// HTTP server.
    pub http: HttpConfig,
    /// Zenoh session and publications.
    pub zenoh: ZenohConfig,
    /// Health: which services must be alive and when a heartbeat is stale.
    pub health: HealthConfig,
}

/// `[gateway.http]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HttpConfig {
    /// Address to listen on (loopback by default: only operators on the vehicle computer).
    pub listen: SocketAddr,
    /// Bearer token required by `PUT /api/v1/settings`; empty = take `ROADPROF_TOKEN`; when
    /// both are empty, settings cannot be changed over HTTP.
    pub token: String,
    /// Largest accepted request body, bytes.
    pub body_limit_bytes: usize,
    /// Time limit of a request until its response starts, ms (the live event stream is not cut).
    pub request_timeout_ms: u64,
    /// How long a settings change waits for observer and classifier to acknowledge, ms.
    pub settings_timeout_ms: u64,
}

impl Default for HttpConfig {
    fn default() -> Self {
        HttpConfig {
            listen: DEFAULT_HTTP_LISTEN
                .parse()
                .unwrap_or(SocketAddr::from(([127, 0, 0, 1], 9650))),
            token: String::new(),
            body_limit_bytes: 16 * 1024,
            request_timeout_ms: 5_000,
            settings_timeout_ms: 1_000,
        }
    }
}

/// `[gateway.zenoh]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ZenohConfig {
    /// Zenoh mode: `peer` (default) or `client` (through a router).
    pub mode: String,
    /// Endpoints to listen on (`tcp/127.0.0.1:7447`).
    pub listen: Vec<String>,
    /// Endpoints to connect to (a router, for the vehicle → cloud link).
    pub connect: Vec<String>,
    /// Multicast scouting (off: peers are configured explicitly).
    pub multicast_scouting: bool,
    /// Gossip scouting (off).
    pub gossip_scouting: bool,
    /// Rate of the periodic state publication per corner, Hz (class changes are published at
    /// once besides). 0 = only on class change.
    pub state_hz: f64,
    /// Rate of the decimated road-estimate publication per corner, Hz of drive time; 0 = off.
    pub road_hz: f64,
    /// No longer a gateway key: the vehicle service makes the segments (`[vehicle]
    /// segment_m`); given here, it is refused with that advice.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub segment_m: Option<f64>,
}

impl Default for ZenohConfig {
    fn default() -> Self {
        ZenohConfig {
            mode: "peer".to_string(),
            listen: vec!["tcp/127.0.0.1:7447".to_string()],
            connect: Vec::new(),
            multicast_scouting: false,
            gossip_scouting: false,
            state_hz: 10.0,
            road_hz: 0.0,
            segment_m: None,
        }
    }
}

/// `[gateway.health]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HealthConfig {
    /// Services whose heartbeat `/health` requires (`acquisition`, `observer`, `classifier`).
    pub services: Vec<String>,
    /// A heartbeat older than this is stale (and `/health` answers 503), s.
    pub stale_after_s: f64,
}

impl Default for HealthConfig {
    fn default() -> Self {
        HealthConfig {
            services: crate::model::PIPELINE_SERVICES
                .iter()
                .map(|k| k.name().to_string())
                .collect(),
            stale_after_s: 3.0,
        }
    }
}

impl GatewayConfig {
    /// Parses the `[gateway]` section of a roadprof config file's text (other sections are the
    /// other services'; a file without `[gateway]` gives the defaults).
    pub fn from_toml_str(text: &str) -> Result<GatewayConfig> {
        let mut table: toml::Table = toml::from_str(text).context("not valid TOML")?;
        Self::from_section(table.remove("gateway").map_or_else(toml::Table::new, |v| {
            v.as_table().cloned().unwrap_or_default()
        }))
    }

    /// Parses the `[gateway]` table (as the boot config carries it, unparsed).
    pub fn from_section(section: toml::Table) -> Result<GatewayConfig> {
        let config: GatewayConfig = toml::Value::Table(section)
            .try_into()
            .map_err(|e: toml::de::Error| anyhow::anyhow!("[gateway]: {e}"))?;
        config.validate()?;
        Ok(config)
    }

    /// Reads and parses a config file.
    pub fn load(path: &Path) -> Result<GatewayConfig> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        Self::from_toml_str(&text).with_context(|| format!("in {}", path.display()))
    }

    /// Checks what serde cannot, naming the key.
    pub fn validate(&self) -> Result<()> {
        for name in &self.health.services {
            if !crate::model::PIPELINE_SERVICES
                .iter()
                .any(|k| k.name() == name)
            {
                bail!(
                    "gateway.health.services: unknown service {name:?}; valid: acquisition, observer, classifier"
                );
            }
        }
        if !matches!(self.zenoh.mode.as_str(), "peer" | "client") {
            bail!(
                "gateway.zenoh.mode = {:?}: expected \"peer\" or \"client\"",
                self.zenoh.mode
            );
        }
        if self.zenoh.mode == "client" && self.zenoh.connect.is_empty() {
            bail!("gateway.zenoh.connect: a client needs at least one router endpoint");
        }
        for (key, hz) in [
            ("state_hz", self.zenoh.state_hz),
            ("road_hz", self.zenoh.road_hz),
        ] {
            if !(hz.is_finite() && (0.0..=1000.0).contains(&hz)) {
                bail!("gateway.zenoh.{key} = {hz}: expected 0 ..= 1000 Hz");
            }
        }
        if let Some(seg) = self.zenoh.segment_m {
            bail!(
                "gateway.zenoh.segment_m = {seg}: the road segments are made by the vehicle service now; \
                 set `segment_m = {seg}` in the [vehicle] section instead"
            );
        }
        if !(self.health.stale_after_s.is_finite() && self.health.stale_after_s > 0.0) {
            bail!(
                "gateway.health.stale_after_s = {}: expected > 0 s",
                self.health.stale_after_s
            );
        }
        if !(64..=16 * 1024 * 1024).contains(&self.http.body_limit_bytes) {
            bail!("gateway.http.body_limit_bytes: expected 64 ..= 16777216");
        }
        if !(1..=600_000).contains(&self.http.request_timeout_ms) {
            bail!("gateway.http.request_timeout_ms: expected 1 ..= 600000");
        }
        if !(1..=60_000).contains(&self.http.settings_timeout_ms) {
            bail!("gateway.http.settings_timeout_ms: expected 1 ..= 60000");
        }
        Ok(())
    }

    /// The services `/health` requires.
    pub fn health_services(&self) -> Vec<ServiceKind> {
        let mut v: Vec<ServiceKind> = self
            .health
            .services
            .iter()
            .filter_map(|n| service_from_name(n))
            .collect();
        v.sort_by_key(|k| *k as u8);
        v.dedup();
        v
    }

    /// The settings token: the config's, else `ROADPROF_TOKEN`'s; `None` when neither is set.
    pub fn token(&self) -> Option<String> {
        Some(self.http.token.clone())
            .filter(|t| !t.is_empty())
            .or_else(|| std::env::var(TOKEN_ENV).ok().filter(|t| !t.is_empty()))
    }

    /// Request time limit.
    pub fn request_timeout(&self) -> Duration {
        Duration::from_millis(self.http.request_timeout_ms)
    }

    /// Settings acknowledgement time limit.
    pub fn settings_timeout(&self) -> Duration {
        Duration::from_millis(self.http.settings_timeout_ms)
    }

    /// The Zenoh session configuration: everything explicit, nothing left to Zenoh's defaults
    /// that would listen on every interface or scout the network.
    pub fn zenoh_config(&self) -> Result<zenoh::Config> {
        let z = &self.zenoh;
        let json = serde_json::json!({
            "mode": z.mode,
            "listen": { "endpoints": z.listen },
            "connect": { "endpoints": z.connect },
            "scouting": {
                "multicast": { "enabled": z.multicast_scouting },
                "gossip": { "enabled": z.gossip_scouting },
            },
        });
        zenoh::Config::from_json5(&json.to_string())
            .map_err(|e| anyhow::anyhow!("gateway.zenoh: {e}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_match_design() {
        let c = GatewayConfig::from_toml_str("").unwrap();
        assert_eq!(c, GatewayConfig::default());
        assert_eq!(c.http.listen.to_string(), "127.0.0.1:9650");
        assert_eq!(c.zenoh.listen, vec!["tcp/127.0.0.1:7447"]);
        assert!(!c.zenoh.multicast_scouting && !c.zenoh.gossip_scouting);
        assert_eq!(c.zenoh.state_hz, 10.0);
        assert_eq!(c.zenoh.road_hz, 0.0);
        c.zenoh_config().unwrap();
    }

    #[test]
    fn section_parsed_and_others_ignored() {
        let c = GatewayConfig::from_toml_str(
            r#"
            [observer]
            whatever = 1
            [gateway.zenoh]
            listen = []
            connect = ["tcp/127.0.0.1:7448"]
            mode = "client"
            road_hz = 20
            [gateway.health]
            services = ["observer", "classifier"]
            "#,
        )
        .unwrap();
        assert_eq!(c.zenoh.mode, "client");
        assert_eq!(c.zenoh.road_hz, 20.0);
        assert_eq!(
            c.health_services(),
            vec![ServiceKind::Observer, ServiceKind::Classifier]
        );
        c.zenoh_config().unwrap();
    }

    #[test]
    fn bad_keys_are_named() {
        for (text, needle) in [
            ("[gateway]\nvehicle = \"x\"", "vehicle"),
            ("[gateway.http]\nlisten = \"nowhere\"", "listen"),
            ("[gateway.zenoh]\nmode = \"router\"", "mode"),
            ("[gateway.zenoh]\nstate_hz = -1", "state_hz"),
            ("[gateway.zenoh]\nmode = \"client\"", "connect"),
            ("[gateway.health]\nservices = [\"gps\"]", "gps"),
            ("[gateway.health]\nstale_after_s = 0", "stale_after_s"),
            ("[gateway.http]\nbody_limit_bytes = 1", "body_limit_bytes"),
            // Moved: the advice names the new place.
            ("[gateway.zenoh]\nsegment_m = 50.0", "[vehicle] section"),
            ("[gateway", "TOML"),
        ] {
            let e = format!("{:#}", GatewayConfig::from_toml_str(text).unwrap_err());
            assert!(e.contains(needle), "{text:?}: {e}");
        }
    }

    /// deploy/roadprof.toml documents every gateway key with its default.
    #[test]
    fn deployed_file_documents_every_key_with_its_default() {
        let text = include_str!("../../../deploy/roadprof.toml");
        let c = GatewayConfig::from_toml_str(text).unwrap();
        assert_eq!(c, GatewayConfig::default());
        let tree = toml::Value::try_from(GatewayConfig::default()).unwrap();
        for (section, table) in tree.as_table().unwrap() {
            let header = format!("[gateway.{section}]");
            let start = text
                .find(&header)
                .unwrap_or_else(|| panic!("{header} missing"));
            let body = &text[start..];
            for key in table.as_table().unwrap().keys() {
                let lines: Vec<&str> = body.lines().collect();
                let at = lines
                    .iter()
                    .position(|l| l.starts_with(&format!("{key} =")))
                    .unwrap_or_else(|| panic!("gateway.{section}.{key} is not in the file"));
                assert!(
                    lines[at - 1].starts_with('#'),
                    "gateway.{section}.{key} has no comment"
                );
            }
        }
    }

    #[test]
    fn token_from_config_first() {
        let mut c = GatewayConfig::default();
        c.http.token = "abc".into();
        assert_eq!(c.token().as_deref(), Some("abc"));
    }
}
