//! The map's settings: the `[map]` section of a roadprof TOML file, every key documented with
//! its default and validated at load; every key can also be set by a `roadprof map` flag.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::aggregate::{DEFAULT_WINDOW, Region};

/// Why the settings were refused.
#[derive(Debug, thiserror::Error)]
#[error("map.{field} = {value}: {reason}")]
pub struct ConfigError {
    /// The key.
    pub field: &'static str,
    /// The value given.
    pub value: String,
    /// What is wrong with it.
    pub reason: String,
}

/// `[map]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MapConfig {
    /// HTTP address (`127.0.0.1:9660`): the map page, GeoJSON, stats, metrics, health.
    pub http: String,
    /// Store directory (`map-store`): holds `map.redb`.
    pub store: PathBuf,
    /// The tiles this instance keeps and answers, a key expression under `roadprof/map`
    /// (`roadprof/map/**` = all; `roadprof/map/<region>/**` = one region).
    pub tiles: String,
    /// Positions accepted, `lon1,lat1,lon2,lat2` (the whole world by default): segments
    /// elsewhere are dropped as `outside_region`.
    pub region: String,
    /// Recent reports per tile its values are drawn from (64).
    pub window: usize,
    /// Largest segment message accepted, bytes (4096; a segment is ≈ 450).
    pub max_message_bytes: usize,
    /// Longest a received segment waits to be committed with others, ms (20).
    pub batch_ms: u64,
    /// Zenoh mode: `peer` or `client` (through a router); empty (the default) = the
    /// `zenoh_config` file's mode, and `peer` without a file.
    pub mode: String,
    /// Zenoh endpoints to listen on (none by default).
    pub listen: Vec<String>,
    /// Zenoh endpoints to connect to, e.g. the routers (none by default).
    pub connect: Vec<String>,
    /// Zenoh JSON5 configuration file (TLS, access control); `listen`/`connect` go on top.
    pub zenoh_config: Option<PathBuf>,
}

impl Default for MapConfig {
    fn default() -> Self {
        MapConfig {
            http: "127.0.0.1:9660".into(),
            store: PathBuf::from("map-store"),
            tiles: format!("{}/**", roadprof_proto::zenoh::MAP_PREFIX),
            region: "-180,-90,180,90".into(),
            window: DEFAULT_WINDOW,
            max_message_bytes: 4096,
            batch_ms: 20,
            mode: String::new(),
            listen: Vec::new(),
            connect: Vec::new(),
            zenoh_config: None,
        }
    }
}

impl MapConfig {
    /// The `[map]` section of a TOML file's text (the defaults when absent), validated.
    pub fn from_toml_str(text: &str) -> Result<MapConfig, ConfigError> {
        let mut table: toml::Table = toml::from_str(text).map_err(|e| ConfigError {
            field: "(file)",
            value: String::new(),
            reason: format!("not valid TOML: {e}"),
        })?;
        let section = table
            .remove("map")
            .unwrap_or_else(|| toml::Value::Table(toml::Table::new()));
        let config: MapConfig = section.try_into().map_err(|e| ConfigError {
            field: "(section)",
            value: String::new(),
            reason: e.to_string(),
        })?;
        config.validate()?;
        Ok(config)
    }

    /// The region, parsed.
    pub fn region(&self) -> Result<Region, ConfigError> {
        Region::parse(&self.region).map_err(|reason| ConfigError {
            field: "region",
            value: self.region.clone(),
            reason,
        })
    }

    /// Checks every key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |field, value: String, reason: &str| ConfigError {
            field,
            value,
            reason: reason.to_string(),
        };
        self.http.parse::<std::net::SocketAddr>().map_err(|_| {
            bad(
                "http",
                self.http.clone(),
                "not an address such as 127.0.0.1:9660",
            )
        })?;
        self.region()?;
        let prefix = roadprof_proto::zenoh::MAP_PREFIX;
        let keyexpr = zenoh::key_expr::KeyExpr::try_from(self.tiles.clone())
            .map_err(|e| bad("tiles", self.tiles.clone(), &e.to_string()))?;
        let all = zenoh::key_expr::KeyExpr::try_from(format!("{prefix}/**"))
            .map_err(|e| bad("tiles", self.tiles.clone(), &e.to_string()))?;
        if !all.includes(&keyexpr) {
            return Err(bad(
                "tiles",
                self.tiles.clone(),
                "must lie under roadprof/map (e.g. roadprof/map/** or roadprof/map/<region>/**)",
            ));
        }
        if !(1..=4096).contains(&self.window) {
            return Err(bad("window", self.window.to_string(), "must be 1..=4096"));
        }
        if !(256..=1 << 20).contains(&self.max_message_bytes) {
            return Err(bad(
                "max_message_bytes",
                self.max_message_bytes.to_string(),
                "must be 256..=1048576",
            ));
        }
        if !(1..=1000).contains(&self.batch_ms) {
            return Err(bad(
                "batch_ms",
                self.batch_ms.to_string(),
                "must be 1..=1000",
            ));
        }
        if !["", "peer", "client"].contains(&self.mode.as_str()) {
            return Err(bad(
                "mode",
                self.mode.clone(),
                "must be peer, client or empty (the file's)",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn defaults_load_and_bad_keys_are_named() {
        assert_eq!(MapConfig::from_toml_str("").unwrap(), MapConfig::default());
        let c = MapConfig::from_toml_str(
            "[map]\nwindow = 16\ntiles = \"roadprof/map/851f9a23fffffff/**\"\n",
        )
        .unwrap();
        assert_eq!(c.window, 16);
        for (text, field) in [
            ("[map]\nwindow = 0", "window"),
            ("[map]\nhttp = \"nowhere\"", "http"),
            ("[map]\ntiles = \"roadprof/*/FL/segment\"", "tiles"),
            ("[map]\nregion = \"1,2,3\"", "region"),
            ("[map]\nbatch_ms = 0", "batch_ms"),
            ("[map]\nmode = \"router\"", "mode"),
        ] {
            let e = MapConfig::from_toml_str(text).unwrap_err();
            assert_eq!(e.field, field, "{text}: {e}");
        }
        // The shipped file documents exactly the defaults.
        let shipped = include_str!("../../../deploy/map.toml");
        assert_eq!(
            MapConfig::from_toml_str(shipped).unwrap(),
            MapConfig::default()
        );
        let e = MapConfig::from_toml_str("[map]\nwindoww = 3").unwrap_err();
        assert!(e.to_string().contains("windoww"), "{e}");
    }
}
