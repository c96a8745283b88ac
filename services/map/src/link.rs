//! The Zenoh side shared by the map, the fleet and the router: one way to build a session's
//! configuration from a JSON5 file and command-line endpoints, and the router process.

use std::path::Path;

/// Why a Zenoh configuration could not be built.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The JSON5 file could not be read or parsed.
    #[error("zenoh config {path}: {reason}")]
    File {
        /// The file.
        path: String,
        /// What went wrong.
        reason: String,
    },
    /// A command-line value was refused by Zenoh.
    #[error("zenoh {field} = {value}: {reason}")]
    Value {
        /// The configuration field (`mode`, `listen/endpoints`, `connect/endpoints`).
        field: &'static str,
        /// The value given.
        value: String,
        /// Zenoh's reason.
        reason: String,
    },
}

/// Sessions a fleet router accepts (Zenoh's own default, 1000, would turn away the
/// thousandth vehicle once a map holds a session).
pub const ROUTER_MAX_SESSIONS: usize = 10_000;

/// How a process joins Zenoh.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Link {
    /// `peer`, `client` or `router`; empty = the file's mode (Zenoh's default, `peer`,
    /// without a file).
    pub mode: String,
    /// Endpoints to listen on; empty = none (with a file: the file's).
    pub listen: Vec<String>,
    /// Endpoints to connect to; empty = none (with a file: the file's).
    pub connect: Vec<String>,
}

impl Link {
    /// The session configuration: the JSON5 `file` when given (TLS, access control and the
    /// rest live there), with the mode and any endpoints given here on top. Without a file,
    /// nothing is left to Zenoh's defaults that would listen on every interface or scout the
    /// network: only the endpoints given, scouting off.
    pub fn config(&self, file: Option<&Path>) -> Result<zenoh::Config, LinkError> {
        let mut config = match file {
            Some(path) => zenoh::Config::from_file(path).map_err(|e| LinkError::File {
                path: path.display().to_string(),
                reason: e.to_string(),
            })?,
            None => {
                let mut c = zenoh::Config::default();
                for (key, value) in [
                    ("scouting/multicast/enabled", "false"),
                    ("scouting/gossip/enabled", "false"),
                    ("listen/endpoints", "[]"),
                    ("connect/endpoints", "[]"),
                    (
                        "transport/unicast/max_sessions",
                        &ROUTER_MAX_SESSIONS.to_string(),
                    ),
                ] {
                    c.insert_json5(key, value).map_err(|e| LinkError::Value {
                        field: "scouting",
                        value: format!("{key}={value}"),
                        reason: e.to_string(),
                    })?;
                }
                c
            }
        };
        if !self.mode.is_empty() {
            let value = serde_json::to_string(&self.mode).unwrap_or_default();
            config
                .insert_json5("mode", &value)
                .map_err(|e| LinkError::Value {
                    field: "mode",
                    value: self.mode.clone(),
                    reason: e.to_string(),
                })?;
        }
        for (field, endpoints) in [
            ("listen/endpoints", &self.listen),
            ("connect/endpoints", &self.connect),
        ] {
            if endpoints.is_empty() {
                continue;
            }
            let value = serde_json::to_string(endpoints).unwrap_or_default();
            config
                .insert_json5(field, &value)
                .map_err(|e| LinkError::Value {
                    field,
                    value: endpoints.join(","),
                    reason: e.to_string(),
                })?;
        }
        Ok(config)
    }
}

/// Runs a Zenoh router until SIGINT or SIGTERM (`roadprof router`): the Zenoh library in
/// router mode, in its own process, where installing `zenohd` would cost too much.
pub async fn run_router(config: zenoh::Config) -> anyhow::Result<()> {
    let listen = config
        .get_json("listen/endpoints")
        .unwrap_or_else(|_| String::from("[]"));
    let session = zenoh::open(config)
        .await
        .map_err(|e| anyhow::anyhow!("zenoh router: {e}"))?;
    // The line tests and scripts wait for.
    eprintln!("router {} listening on {listen}", session.zid());
    roadprof_gateway::cli::shutdown_signal().await;
    session
        .close()
        .await
        .map_err(|e| anyhow::anyhow!("zenoh router close: {e}"))?;
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn explicit_config_without_a_file() {
        let link = Link {
            mode: "client".into(),
            listen: vec![],
            connect: vec!["tcp/127.0.0.1:7999".into()],
        };
        let c = link.config(None).unwrap();
        let json = format!("{c}");
        assert!(json.contains("\"client\""), "{json}");
        assert!(json.contains("tcp/127.0.0.1:7999"), "{json}");
        assert_eq!(
            c.get_json("transport/unicast/max_sessions").unwrap(),
            ROUTER_MAX_SESSIONS.to_string()
        );
        let bad = Link {
            mode: "boss".into(),
            ..Link::default()
        };
        assert!(matches!(
            bad.config(None),
            Err(LinkError::Value { field: "mode", .. })
        ));
        let missing = Link::default().config(Some(Path::new("/nonexistent/z.json5")));
        assert!(matches!(missing, Err(LinkError::File { .. })));
    }
}
